//! The U-Net localizer: ONNX inference of the gradient-circle network
//! through ONNX Runtime (the `ort` crate, `load-dynamic`), then the circle
//! locator.
//!
//! The ONNX Runtime shared library is not linked at build time: it is
//! loaded at start from `localizer.onnxruntime` (config) or the
//! `ORT_DYLIB_PATH` environment variable, fetched by
//! `scripts/fetch-onnxruntime.sh`. A missing library or model is one
//! [`VisionError`] naming the path and the setting. One session is made at
//! start with the configured thread count and reused for every frame.
//!
//! Per frame: the frame (any size) is resampled by pixel-area averaging to
//! the model's input size and normalized, the network paints the target
//! image, the locator finds big-small circle pairs, and their positions are
//! mapped back to frame pixels; the angle is computed there (so a
//! non-square resize does not bend it).

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use opencv::core::MatTraitConst;
use ort::environment::Environment;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;
use serde::Deserialize;

use crate::config::LocalizerConfig;
use crate::vision::circles::{
    ChwView, CircleObject, CirclePeak, LocatorParams, find_peaks, locate_circles,
    pair_peaks_and_rest,
};
use crate::vision::refine::{Kept, Outcome, PoseRefiner};
use crate::vision::targets::{TargetCase, TargetSpec};
use crate::vision::{Detection, Frame, Localizer, Method, VisionError, angle_of_px};

/// `models/unet.toml`, as written by `training/train_unet.py`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMeta {
    model: RawModel,
    normalization: RawNorm,
    target: RawTarget,
    locator: RawLocator,
    classes: Vec<RawClass>,
    #[serde(default)]
    training: toml::Table,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModel {
    onnx: String,
    input_name: String,
    output_name: String,
    input_width: usize,
    input_height: usize,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNorm {
    mean: [f32; 3],
    std: [f32; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTarget {
    case: u32,
    big_radius_px: f64,
    small_radius_px: f64,
    end_fraction: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLocator {
    peak_threshold: f32,
    #[serde(default)]
    window_fraction: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawClass {
    name: String,
    colour: [u8; 3],
    symmetry_deg: f64,
    pair_distance_px: [f64; 2],
}

/// A class the model knows.
#[derive(Debug, Clone, PartialEq)]
pub struct UnetClass {
    pub name: String,
    pub colour: [u8; 3],
    pub symmetry_deg: f64,
    /// distance range between the two circles of one object (model px)
    pub pair_distance_px: [f64; 2],
}

/// What the model expects and how to read its output (from `unet.toml`).
#[derive(Debug, Clone, PartialEq)]
pub struct UnetMeta {
    /// the `.toml` it came from
    pub path: PathBuf,
    /// the model file's name, as the training wrote it
    pub onnx_file: String,
    pub input_name: String,
    pub output_name: String,
    /// model input size (px)
    pub input_width: usize,
    pub input_height: usize,
    /// input = (rgb / 255 - mean) / std
    pub mean: [f32; 3],
    pub std: [f32; 3],
    pub target: TargetSpec,
    pub peak_threshold: f32,
    /// the locator's mean-shift window (fraction of a circle's radius)
    pub window_fraction: Option<f64>,
    pub classes: Vec<UnetClass>,
    /// the training run's summary, as written
    pub training: toml::Table,
}

impl UnetMeta {
    /// Read and check a model description.
    pub fn load(path: &Path) -> Result<UnetMeta, VisionError> {
        let bad = |reason: String| VisionError::Model {
            name: "unet".into(),
            path: path.to_path_buf(),
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| {
            bad(format!(
                "cannot read the model description: {e} (it is written beside the .onnx by training/train_unet.py)"
            ))
        })?;
        let raw: RawMeta = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
        let case = TargetCase::from_number(raw.target.case)
            .ok_or_else(|| bad(format!("target.case = {}: must be 1 or 2", raw.target.case)))?;
        let m = &raw.model;
        if m.input_width < 8 || m.input_height < 8 || m.input_width > 8192 || m.input_height > 8192
        {
            return Err(bad(format!(
                "model input {}x{} px is not a usable size",
                m.input_width, m.input_height
            )));
        }
        if raw
            .normalization
            .std
            .iter()
            .any(|s| !(s.is_finite() && *s > 0.0))
        {
            return Err(bad("normalization.std must be positive".into()));
        }
        let t = &raw.target;
        if !(t.small_radius_px > 0.0 && t.big_radius_px > t.small_radius_px) {
            return Err(bad(
                "target radii: need 0 < small_radius_px < big_radius_px".into(),
            ));
        }
        if let Some(w) = raw.locator.window_fraction
            && !(w > 0.1 && w <= 2.0)
        {
            return Err(bad(format!(
                "locator.window_fraction = {w}: must be in (0.1, 2]"
            )));
        }
        if raw.classes.is_empty() {
            return Err(bad("no [[classes]]".into()));
        }
        for c in &raw.classes {
            let r = c.pair_distance_px;
            if !(r[0] >= 0.0 && r[1] > r[0]) {
                return Err(bad(format!(
                    "class `{}`: pair_distance_px [{}, {}] is not a range",
                    c.name, r[0], r[1]
                )));
            }
        }
        Ok(UnetMeta {
            path: path.to_path_buf(),
            onnx_file: m.onnx.clone(),
            input_name: m.input_name.clone(),
            output_name: m.output_name.clone(),
            input_width: m.input_width,
            input_height: m.input_height,
            mean: raw.normalization.mean,
            std: raw.normalization.std,
            target: TargetSpec {
                case,
                big_radius_px: t.big_radius_px,
                small_radius_px: t.small_radius_px,
                end_fraction: t.end_fraction,
            },
            peak_threshold: raw.locator.peak_threshold,
            window_fraction: raw.locator.window_fraction,
            classes: raw
                .classes
                .iter()
                .map(|c| UnetClass {
                    name: c.name.clone(),
                    colour: c.colour,
                    symmetry_deg: c.symmetry_deg,
                    pair_distance_px: c.pair_distance_px,
                })
                .collect(),
            training: raw.training,
        })
    }

    /// The locator's parameters for this model.
    pub fn locator_params(&self) -> LocatorParams {
        let mut p = LocatorParams::new(
            self.target,
            self.classes.iter().map(|c| c.colour).collect(),
            self.classes.iter().map(|c| c.pair_distance_px).collect(),
        );
        p.peak_threshold = self.peak_threshold;
        if let Some(w) = self.window_fraction {
            p.window_fraction = w;
        }
        p
    }
}

/// Where the model and the runtime library are, and how many threads.
#[derive(Debug, Clone, PartialEq)]
pub struct UnetOptions {
    /// the `.onnx` file
    pub model: PathBuf,
    /// its description; default: the model path with `.toml`
    pub meta: Option<PathBuf>,
    /// the ONNX Runtime shared library
    pub onnxruntime: PathBuf,
    /// which setting named `onnxruntime` (for messages)
    pub onnxruntime_setting: String,
    /// intra-op threads of the session
    pub threads: usize,
    /// with a refiner: circles left unpaired at least this bright are
    /// looked for as parts by their snapshot (`localizer.lone_circles`;
    /// `None`: dropped)
    pub lone_circles: Option<f32>,
}

impl UnetOptions {
    /// From the cell config; `ORT_DYLIB_PATH`, when set, names the library instead.
    pub fn from_config(cfg: &LocalizerConfig) -> UnetOptions {
        let (onnxruntime, setting) = match std::env::var_os("ORT_DYLIB_PATH") {
            Some(p) if !p.is_empty() => (PathBuf::from(p), "ORT_DYLIB_PATH".to_string()),
            _ => (cfg.onnxruntime.clone(), "localizer.onnxruntime".to_string()),
        };
        UnetOptions {
            model: cfg.unet_model.clone(),
            meta: None,
            onnxruntime,
            onnxruntime_setting: setting,
            threads: cfg.unet_threads.max(1) as usize,
            lone_circles: cfg.lone_circles.map(|t| t as f32),
        }
    }
}

/// What to do about a missing or unloadable ONNX Runtime library.
const ORT_HINT: &str = "install it with scripts/setup.sh (or scripts/fetch-onnxruntime.sh), \
    or name a libonnxruntime.so in the cell file's `localizer.onnxruntime` \
    or in the ORT_DYLIB_PATH environment variable (which wins when set)";

/// The process's one ONNX Runtime environment (ONNX Runtime allows one).
static ENVIRONMENT: Mutex<Option<Environment>> = Mutex::new(None);

fn environment(lib: &Path, setting: &str) -> Result<Environment, VisionError> {
    let lib_err = |reason: String| VisionError::Library {
        path: lib.to_path_buf(),
        setting: setting.to_string(),
        reason,
    };
    let mut guard = ENVIRONMENT
        .lock()
        .map_err(|_| lib_err("the ONNX Runtime environment lock is poisoned".into()))?;
    if let Some(env) = guard.as_ref() {
        return Ok(env.clone());
    }
    if !lib.is_file() {
        return Err(lib_err(format!(
            "ONNX Runtime library not found; {ORT_HINT}"
        )));
    }
    let abs = std::fs::canonicalize(lib).map_err(|e| lib_err(format!("{e}; {ORT_HINT}")))?;
    let env = ort::init_from(&abs)
        .map_err(|e| lib_err(format!("cannot load it: {e}; {ORT_HINT}")))?
        .with_name("pickcell")
        .build()
        .map_err(|e| lib_err(e.to_string()))?;
    tracing::info!(library = %abs.display(), "ONNX Runtime loaded");
    *guard = Some(env.clone());
    Ok(env)
}

/// Pixel-area resampling weights along one axis: for each output pixel, the
/// source pixels it covers and their shares (summing to 1).
fn area_weights(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    let s = src as f64 / dst as f64;
    (0..dst)
        .map(|x| {
            if src == dst {
                return vec![(x, 1.0)];
            }
            if s < 1.0 {
                // upsampling: linear interpolation between pixel centres
                let p = ((x as f64 + 0.5) * s - 0.5).clamp(0.0, (src - 1) as f64);
                let i = p.floor() as usize;
                let f = p - i as f64;
                let j = (i + 1).min(src - 1);
                return vec![(i, (1.0 - f) as f32), (j, f as f32)];
            }
            let (a, b) = (x as f64 * s, (x as f64 + 1.0) * s);
            let mut w = Vec::new();
            let mut i = a.floor() as usize;
            while (i as f64) < b && i < src {
                let lo = a.max(i as f64);
                let hi = b.min(i as f64 + 1.0);
                if hi > lo {
                    w.push((i, ((hi - lo) / s) as f32));
                }
                i += 1;
            }
            w
        })
        .collect()
}

/// The channel order of packed 8-bit pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChannelOrder {
    Rgb,
    Bgr,
}

/// Resample a packed 8-bit 3-channel image (`src`, `w` x `h`) to `dw` x `dh`
/// by pixel-area averaging (linear interpolation when enlarging), as
/// channel-major RGB floats in 0..=1. Used by the localizer and by the
/// dataset generator, so training images and live frames are resized alike.
pub fn resample_to_chw(
    src: &[u8],
    w: usize,
    h: usize,
    order: ChannelOrder,
    dw: usize,
    dh: usize,
) -> Result<Vec<f32>, VisionError> {
    if w == 0 || h == 0 || src.len() != w * h * 3 {
        return Err(VisionError::BadFrame {
            reason: format!("{} bytes for a {w}x{h} 3-channel image", src.len()),
        });
    }
    let wx = area_weights(w, dw);
    let wy = area_weights(h, dh);
    // where each output channel (R, G, B) sits in a source pixel
    let at: [usize; 3] = match order {
        ChannelOrder::Rgb => [0, 1, 2],
        ChannelOrder::Bgr => [2, 1, 0],
    };
    // vertical pass: dh x w x 3 (the source's channel order), whole rows
    // at a time
    let mut tmp = vec![0.0f32; dh * w * 3];
    for (ws, out) in wy.iter().zip(tmp.chunks_exact_mut(w * 3)) {
        for &(i, f) in ws {
            for (o, &p) in out.iter_mut().zip(&src[i * w * 3..(i + 1) * w * 3]) {
                *o += f * f32::from(p);
            }
        }
    }
    // horizontal pass into RGB planes
    let plane = dw * dh;
    let mut out = vec![0.0f32; 3 * plane];
    let (rp, rest) = out.split_at_mut(plane);
    let (gp, bp) = rest.split_at_mut(plane);
    for (y, row) in tmp.chunks_exact(w * 3).enumerate() {
        let span = y * dw..(y + 1) * dw;
        let planes = rp[span.clone()]
            .iter_mut()
            .zip(&mut gp[span.clone()])
            .zip(&mut bp[span]);
        for (ws, ((r, g), b)) in wx.iter().zip(planes) {
            let (mut sr, mut sg, mut sb) = (0.0f32, 0.0f32, 0.0f32);
            for &(i, f) in ws {
                let p = &row[i * 3..i * 3 + 3];
                sr += f * p[at[0]];
                sg += f * p[at[1]];
                sb += f * p[at[2]];
            }
            *r = sr / 255.0;
            *g = sg / 255.0;
            *b = sb / 255.0;
        }
    }
    Ok(out)
}

/// One object found by the U-Net, in frame pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct UnetObject {
    pub class: usize,
    /// centre (frame px)
    pub center_px: [f64; 2],
    /// `atan2(-dv, du)` of big -> small circle in frame px (degrees)
    pub angle_deg: f64,
    /// the circles' intensities (0..1)
    pub score: f32,
    /// centre and angle come from the refinement (`refine.rs`), not the circles
    pub refined: bool,
}

/// How many detections the refinement improved, and how many it left as the
/// circles gave them (and why), since the localizer was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct RefineCounts {
    pub refined: usize,
    pub no_convergence: usize,
    pub low_correlation: usize,
    pub moved: usize,
    pub unknown_class: usize,
    /// detections dropped: they did not look like their part at all
    /// (`localizer.refine_reject_below`)
    pub rejected: usize,
    /// of `refined`, those refined from one end of the snapshot alone, the
    /// whole matching too poorly (`localizer.refine_from_end`)
    pub refined_from_end: usize,
    /// circles the network painted alone that were looked for as parts
    /// (`localizer.lone_circles`), and the parts found that way
    pub lone_searched: usize,
    pub lone_found: usize,
}

/// At most this many lone circles of a frame are looked for as parts, the
/// brightest first: each costs a search of its snapshot (about 5 ms on
/// the 2-core host). On the photographed validation tables one found 94.0 %
/// of the parts, two or three 95.1 %, at 60, 48 and 43 fps on the varied
/// judging set (docs/surfaces.md, stop 35).
pub const MAX_LONE_SEARCHES: usize = 2;

/// A lone circle's hypotheses are this far apart in angle (deg).
pub const LONE_STEP_DEG: f64 = 15.0;

/// How far (frame px) the centre of a part lies from one of its circles,
/// towards its angle: `pair` is the big-to-small distance. Case 2 puts the
/// big circle at the centre, case 1 the two circles at the ends.
fn circle_lever(case: TargetCase, big: bool, pair: f64) -> f64 {
    match (case, big) {
        (TargetCase::Two, true) => 0.0,
        (TargetCase::Two, false) => -pair,
        (TargetCase::One, true) => 0.5 * pair,
        (TargetCase::One, false) => -0.5 * pair,
    }
}

/// The poses (frame px, deg) a part may have whose only circle the network
/// painted is at `c`, its centre `lever` px from it towards the angle
/// ([`circle_lever`]): one every [`LONE_STEP_DEG`].
fn lone_hypotheses(c: [f64; 2], lever: f64) -> Vec<([f64; 2], f64)> {
    let n = (360.0 / LONE_STEP_DEG).round() as usize;
    (0..n)
        .filter_map(|k| {
            let a = k as f64 * LONE_STEP_DEG;
            let (s, co) = a.to_radians().sin_cos();
            // at the centre, the refinement's own half turn covers the rest
            (lever != 0.0 || a < 180.0).then_some(([c[0] + lever * co, c[1] - lever * s], a))
        })
        .collect()
}

/// Whether a lone circle of class `class` at `c` (frame px) may be a part
/// not among `kept`: a circle on a part of its class (that part's other
/// circle, or a stray peak on it) is none; one on a part of another class
/// may be a part lying across it.
fn may_be_new(r: &PoseRefiner, kept: &[UnetObject], class: usize, c: [f64; 2]) -> bool {
    !kept
        .iter()
        .any(|o| o.class == class && r.covers(o.class, o.center_px, o.angle_deg, c))
}

/// Whether a part of class `class` the search found centred at `c` (frame
/// px) is new: it lies on no part of its class, and its centre is not
/// within its half-width of a part of another class (a look-alike's
/// snapshot matched on that part).
fn is_new(r: &PoseRefiner, kept: &[UnetObject], class: usize, c: [f64; 2]) -> bool {
    let across = r.reach_px(class).map_or(0.0, |q| q[1]);
    may_be_new(r, kept, class, c)
        && !kept
            .iter()
            .any(|o| (o.center_px[0] - c[0]).hypot(o.center_px[1] - c[1]) < across)
}

/// A point of the model's image in a `width` x `height` frame (pixel-area
/// resampling's geometry).
fn model_to_frame(meta: &UnetMeta, p: [f64; 2], width: usize, height: usize) -> [f64; 2] {
    let sx = width as f64 / meta.input_width as f64;
    let sy = height as f64 / meta.input_height as f64;
    [(p[0] + 0.5) * sx - 0.5, (p[1] + 0.5) * sy - 0.5]
}

/// The U-Net localizer: one ONNX Runtime session, reused for every frame.
pub struct UnetLocalizer {
    session: Session,
    meta: UnetMeta,
    params: LocatorParams,
    model_path: PathBuf,
    refiner: Option<PoseRefiner>,
    counts: RefineCounts,
    /// `UnetOptions::lone_circles`
    lone_circles: Option<f32>,
    /// the circles the last [`Self::decode`] left unpaired (model px,
    /// brightest first), for [`Self::refine_objects`] to look at
    lone: Vec<CirclePeak>,
}

impl UnetLocalizer {
    /// Load the runtime library, the model description and the model.
    pub fn new(opts: &UnetOptions) -> Result<UnetLocalizer, VisionError> {
        let meta_path = opts
            .meta
            .clone()
            .unwrap_or_else(|| opts.model.with_extension("toml"));
        if !opts.model.is_file() {
            return Err(VisionError::Model {
                name: "unet".into(),
                path: opts.model.clone(),
                reason: "model file not found (setting `localizer.unet_model`)".into(),
            });
        }
        let meta = UnetMeta::load(&meta_path)?;
        let env = environment(&opts.onnxruntime, &opts.onnxruntime_setting)?;
        let model_err = |reason: String| VisionError::Model {
            name: "unet".into(),
            path: opts.model.clone(),
            reason,
        };
        let session = Session::builder(&env)
            .map_err(|e| model_err(e.to_string()))?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(|e| model_err(e.to_string()))?
            .with_intra_threads(opts.threads)
            .map_err(|e| model_err(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| model_err(e.to_string()))?
            .commit_from_file(&opts.model)
            .map_err(|e| model_err(format!("ONNX Runtime cannot load it: {e}")))?;
        for (what, name, list) in [
            ("input", &meta.input_name, session.inputs()),
            ("output", &meta.output_name, session.outputs()),
        ] {
            if !list.iter().any(|o| o.name() == name.as_str()) {
                return Err(model_err(format!(
                    "has no {what} `{name}` (from {}); it has {:?}",
                    meta.path.display(),
                    list.iter()
                        .map(|o| o.name().to_string())
                        .collect::<Vec<_>>()
                )));
            }
        }
        let params = meta.locator_params();
        Ok(UnetLocalizer {
            session,
            meta,
            params,
            model_path: opts.model.clone(),
            refiner: None,
            counts: RefineCounts::default(),
            lone_circles: opts.lone_circles,
            lone: Vec::new(),
        })
    }

    /// Refine every detection of [`Localizer::locate`] with this refiner
    /// (made for this model's classes, in its order: [`Self::refine_classes`]).
    pub fn set_refiner(&mut self, refiner: Option<PoseRefiner>) {
        self.refiner = refiner;
    }

    /// The model's classes as the refiner takes them: name and symmetry.
    pub fn refine_classes(&self) -> Vec<(String, f64)> {
        self.meta
            .classes
            .iter()
            .map(|c| (c.name.clone(), c.symmetry_deg))
            .collect()
    }

    pub fn refine_counts(&self) -> RefineCounts {
        self.counts
    }

    /// Refine objects found in `frame` (BGR, the camera's own size) in place;
    /// without a refiner, nothing changes.
    pub fn refine_objects(
        &mut self,
        frame: &opencv::core::Mat,
        objs: &mut Vec<UnetObject>,
    ) -> Result<(), VisionError> {
        let Some(r) = &self.refiner else {
            return Ok(());
        };
        if objs.is_empty() && self.lone.is_empty() {
            return Ok(());
        }
        let grey = r.prepare(frame)?;
        let mut kept = Vec::with_capacity(objs.len());
        for mut o in objs.drain(..) {
            match r.refine(&grey, o.class, o.center_px, o.angle_deg)? {
                Outcome::Refined {
                    center_px,
                    angle_deg,
                    from_end,
                    ..
                } => {
                    o.center_px = center_px;
                    o.angle_deg = angle_deg;
                    o.refined = true;
                    self.counts.refined += 1;
                    self.counts.refined_from_end += usize::from(from_end);
                }
                Outcome::Kept(k) => match k {
                    Kept::NoConvergence => self.counts.no_convergence += 1,
                    Kept::LowCorrelation(_) => self.counts.low_correlation += 1,
                    Kept::Moved { .. } => self.counts.moved += 1,
                    Kept::UnknownClass => self.counts.unknown_class += 1,
                },
                Outcome::Rejected { .. } => {
                    self.counts.rejected += 1;
                    continue;
                }
            }
            kept.push(o);
        }
        let lone = std::mem::take(&mut self.lone);
        let (w, h) = (frame.cols().max(0) as usize, frame.rows().max(0) as usize);
        for p in lone.iter().take(MAX_LONE_SEARCHES) {
            let c = model_to_frame(&self.meta, p.center_px, w, h);
            let Some(pair) = self.meta.classes.get(p.class).map(|k| k.pair_distance_px) else {
                continue;
            };
            if !may_be_new(r, &kept, p.class, c) {
                continue;
            }
            self.counts.lone_searched += 1;
            let scale = 0.5
                * (w as f64 / self.meta.input_width as f64
                    + h as f64 / self.meta.input_height as f64);
            let pair_px = 0.5 * (pair[0] + pair[1]) * scale;
            let lever = circle_lever(self.meta.target.case, p.big, pair_px);
            let hyps = lone_hypotheses(c, lever);
            // a circle at the centre places it as the network's pair
            // would; one off it leaves the centre as uncertain as the turn
            // between two hypotheses, at its lever
            let shift = r.max_shift_px() + lever.abs() * (0.5 * LONE_STEP_DEG).to_radians().sin();
            let turn = 0.5 * LONE_STEP_DEG + r.max_turn_deg();
            let Some(f) = r.search(&grey, p.class, &hyps, shift, turn)? else {
                continue;
            };
            // the search's alignments run at half size and are cut short:
            // a part only if the refinement, from its pose, refines it at
            // full size by its own rules
            let (center_px, angle_deg) = match r.refine(&grey, p.class, f.center_px, f.angle_deg)? {
                Outcome::Refined {
                    center_px,
                    angle_deg,
                    ..
                } => (center_px, angle_deg),
                _ => continue,
            };
            if !is_new(r, &kept, p.class, center_px) {
                continue;
            }
            self.counts.lone_found += 1;
            kept.push(UnetObject {
                class: p.class,
                center_px,
                angle_deg,
                score: p.peak,
                refined: true,
            });
        }
        *objs = kept;
        Ok(())
    }

    pub fn meta(&self) -> &UnetMeta {
        &self.meta
    }

    /// Normalize a channel-major RGB image (0..=1) of the model's size in place.
    pub fn normalize(&self, chw: &mut [f32]) {
        let plane = self.meta.input_width * self.meta.input_height;
        for (c, p) in chw.chunks_mut(plane).take(3).enumerate() {
            let (m, s) = (self.meta.mean[c], self.meta.std[c]);
            for x in p {
                *x = (*x - m) / s;
            }
        }
    }

    /// Run the network on a normalized channel-major input of the model's
    /// size; returns the target image (3 x H x W, channel-major).
    pub fn infer(&mut self, input: &[f32]) -> Result<Vec<f32>, VisionError> {
        let (w, h) = (self.meta.input_width, self.meta.input_height);
        let err = |reason: String| VisionError::Compute {
            what: format!("U-Net {}", self.model_path.display()),
            reason,
        };
        if input.len() != 3 * w * h {
            return Err(err(format!(
                "input has {} values, the model takes 3x{h}x{w}",
                input.len()
            )));
        }
        let tensor = TensorRef::from_array_view(([1usize, 3, h, w], input))
            .map_err(|e| err(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![self.meta.input_name.as_str() => tensor])
            .map_err(|e| err(e.to_string()))?;
        let out = outputs
            .get(self.meta.output_name.as_str())
            .ok_or_else(|| err(format!("no output `{}`", self.meta.output_name)))?;
        let (shape, data) = out
            .try_extract_tensor::<f32>()
            .map_err(|e| err(e.to_string()))?;
        if data.len() != 3 * w * h {
            return Err(err(format!(
                "output shape {shape:?}, expected [1, 3, {h}, {w}]"
            )));
        }
        Ok(data.to_vec())
    }

    /// Decode a target image of the model's size into objects (model px).
    /// With a refiner and `lone_circles`, the circles left unpaired, down
    /// to that brightness, are kept for [`Self::refine_objects`] of the
    /// same frame.
    pub fn decode(&mut self, target: &[f32]) -> Result<Vec<CircleObject>, VisionError> {
        let view = ChwView {
            width: self.meta.input_width,
            height: self.meta.input_height,
            data: target,
        };
        let err = |e: crate::vision::circles::CircleError| VisionError::Compute {
            what: "circle locator".into(),
            reason: e.to_string(),
        };
        self.lone.clear();
        let Some(lone) = self.lone_circles.filter(|_| self.refiner.is_some()) else {
            return locate_circles(&view, &self.params).map_err(err);
        };
        // peaks down to the lone bound; those at the locator's own
        // threshold pair as without it (a fainter peak suppresses none)
        let mut low = self.params.clone();
        low.peak_threshold = lone.min(self.params.peak_threshold);
        let peaks = find_peaks(&view, &low).map_err(err)?;
        let (strong, weak): (Vec<CirclePeak>, Vec<CirclePeak>) = peaks
            .into_iter()
            .partition(|p| p.peak >= self.params.peak_threshold);
        let (objs, mut rest) = pair_peaks_and_rest(&strong, &self.params);
        rest.extend(weak);
        rest.sort_by(|a, b| b.peak.total_cmp(&a.peak));
        self.lone = rest;
        Ok(objs)
    }

    /// The whole localization of one packed 8-bit image: resample,
    /// normalize, infer, decode, map back to frame pixels.
    pub fn locate_pixels(
        &mut self,
        pixels: &[u8],
        width: usize,
        height: usize,
        order: ChannelOrder,
    ) -> Result<Vec<UnetObject>, VisionError> {
        let (mw, mh) = (self.meta.input_width, self.meta.input_height);
        let mut input = resample_to_chw(pixels, width, height, order, mw, mh)?;
        self.normalize(&mut input);
        let target = self.infer(&input)?;
        let found = self.decode(&target)?;
        Ok(self.to_frame(&found, width, height))
    }

    /// Objects of the model's image mapped to a `width` x `height` frame
    /// (pixel-area resampling's geometry; the angle computed in the frame).
    pub fn to_frame(&self, found: &[CircleObject], width: usize, height: usize) -> Vec<UnetObject> {
        let to_frame = |p: [f64; 2]| model_to_frame(&self.meta, p, width, height);
        found
            .iter()
            .map(|o| {
                let (b, s) = (to_frame(o.big_px), to_frame(o.small_px));
                UnetObject {
                    class: o.class,
                    center_px: to_frame(o.center_px),
                    angle_deg: angle_of_px(s[0] - b[0], s[1] - b[1]),
                    score: o.score,
                    refined: false,
                }
            })
            .collect()
    }
}

impl Localizer for UnetLocalizer {
    fn locate(&mut self, frame: &Frame) -> Result<Vec<Detection>, VisionError> {
        let bytes = frame.bgr_bytes()?;
        let (w, h) = (frame.width_px() as usize, frame.height_px() as usize);
        let mut objs = self.locate_pixels(&bytes, w, h, ChannelOrder::Bgr)?;
        self.refine_objects(&frame.image, &mut objs)?;
        Ok(objs
            .into_iter()
            .filter_map(|o| {
                let class = self.meta.classes.get(o.class)?;
                Some(Detection {
                    class: class.name.clone(),
                    center_px: o.center_px,
                    angle_deg: o.angle_deg,
                    score: f64::from(o.score.clamp(0.0, 1.0)),
                    method: if o.refined {
                        Method::UnetRefined
                    } else {
                        Method::UnetCircles
                    },
                    center_minmax_px: None,
                    inliers: None,
                })
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_circle_on_a_found_part_is_new_only_if_of_another_class_and_off_its_centre() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let camera = crate::vision::calibration::CameraCalibration::load(
            &root.join("calibration/camera.toml"),
        )
        .expect("camera");
        let classes = vec![
            ("aluminium".to_string(), 180.0),
            ("plastic".to_string(), 180.0),
        ];
        let r = PoseRefiner::load(
            camera,
            &root.join("models/sift"),
            &classes,
            crate::vision::refine::RefineOptions::default(),
        )
        .expect("refiner");
        let [along, across] = r.reach_px(0).expect("aluminium");
        assert!(along > 2.0 * across && across > 4.0, "{along} x {across}");
        // an aluminium part found at (300, 200), along the frame's u axis
        let kept = [UnetObject {
            class: 0,
            center_px: [300.0, 200.0],
            angle_deg: 0.0,
            score: 1.0,
            refined: true,
        }];
        let on_end = [300.0 + 0.7 * along, 200.0];
        let off = [300.0 + along + 10.0, 200.0];
        // on it: a circle of its own class is that part's; one of another
        // class may be a part across it
        assert!(!may_be_new(&r, &kept, 0, on_end));
        assert!(may_be_new(&r, &kept, 1, on_end));
        assert!(may_be_new(&r, &kept, 0, off));
        // found there: new if of another class and off the centre
        assert!(is_new(&r, &kept, 1, on_end));
        assert!(!is_new(&r, &kept, 0, on_end));
        assert!(!is_new(&r, &kept, 1, [301.0, 200.5]));
        assert!(is_new(&r, &kept, 0, off));
        // an unknown class has no width: only its own class's parts count
        assert!(is_new(&r, &kept, 7, [301.0, 200.5]));
    }

    #[test]
    fn area_weights_cover_each_output_once() {
        for (src, dst) in [(640, 288), (480, 288), (288, 288), (100, 300)] {
            let w = area_weights(src, dst);
            assert_eq!(w.len(), dst);
            for ws in &w {
                let s: f32 = ws.iter().map(|x| x.1).sum();
                assert!((s - 1.0).abs() < 1e-5, "{src}->{dst}: {s}");
            }
        }
        // 4 -> 2: each output averages two inputs
        assert_eq!(area_weights(4, 2)[1], vec![(2, 0.5), (3, 0.5)]);
    }

    #[test]
    fn resampling_keeps_a_flat_image_and_swaps_bgr() {
        let (w, h) = (64, 48);
        let mut px = vec![0u8; w * h * 3];
        for p in px.chunks_mut(3) {
            p.copy_from_slice(&[10, 100, 250]);
        }
        let out = resample_to_chw(&px, w, h, ChannelOrder::Bgr, 30, 20).expect("resample");
        let plane = 600;
        assert!(
            (out[5] - 250.0 / 255.0).abs() < 1e-5,
            "R from the BGR's third byte"
        );
        assert!((out[plane + 5] - 100.0 / 255.0).abs() < 1e-5);
        assert!((out[2 * plane + 599] - 10.0 / 255.0).abs() < 1e-5);
        assert!(resample_to_chw(&px[1..], w, h, ChannelOrder::Rgb, 30, 20).is_err());
    }

    const SAMPLE_META: &str = r#"
[model]
onnx = "none.onnx"
input_name = "image"
output_name = "target"
input_width = 288
input_height = 288
[normalization]
mean = [0.5, 0.5, 0.5]
std = [0.25, 0.25, 0.25]
[target]
case = 2
big_radius_px = 7.0
small_radius_px = 4.0
end_fraction = 0.7
[locator]
peak_threshold = 0.4
[[classes]]
name = "plastic"
colour = [0, 255, 0]
symmetry_deg = 180.0
pair_distance_px = [8.0, 20.0]
"#;

    #[test]
    fn model_description_is_checked() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("m.toml");
        std::fs::write(&p, SAMPLE_META).expect("write");
        let m = UnetMeta::load(&p).expect("valid");
        assert_eq!(m.target.case, TargetCase::Two);
        assert_eq!(m.locator_params().pair_distance_px, vec![[8.0, 20.0]]);
        std::fs::write(&p, SAMPLE_META.replace("case = 2", "case = 3")).expect("write");
        let e = UnetMeta::load(&p).expect_err("bad case").to_string();
        assert!(e.contains("m.toml") && e.contains("case"), "{e}");
        std::fs::write(&p, SAMPLE_META.replace("[8.0, 20.0]", "[20.0, 8.0]")).expect("write");
        assert!(UnetMeta::load(&p).is_err());
        let with_window = SAMPLE_META.replace(
            "peak_threshold = 0.4",
            "peak_threshold = 0.4\nwindow_fraction = 1.1",
        );
        std::fs::write(&p, &with_window).expect("write");
        let m = UnetMeta::load(&p).expect("valid window");
        assert_eq!(m.locator_params().window_fraction, 1.1);
        std::fs::write(&p, with_window.replace("1.1", "0.0")).expect("write");
        let e = UnetMeta::load(&p).expect_err("bad window").to_string();
        assert!(e.contains("window_fraction"), "{e}");
    }

    #[test]
    fn missing_model_and_library_name_the_path_and_setting() {
        let dir = tempfile::tempdir().expect("tempdir");
        let opts = UnetOptions {
            model: dir.path().join("none.onnx"),
            meta: None,
            onnxruntime: dir.path().join("libonnxruntime.so"),
            onnxruntime_setting: "localizer.onnxruntime".into(),
            threads: 1,
            lone_circles: None,
        };
        let e = UnetLocalizer::new(&opts).err().expect("no model");
        let msg = e.to_string();
        assert!(
            msg.contains("none.onnx") && msg.contains("localizer.unet_model"),
            "{msg}"
        );
        // with a model file present, the library is the next thing missing
        std::fs::write(&opts.model, b"not onnx").expect("write");
        std::fs::write(opts.model.with_extension("toml"), SAMPLE_META).expect("write");
        let e = UnetLocalizer::new(&opts).err().expect("no library");
        let msg = e.to_string();
        assert!(
            msg.contains("libonnxruntime.so") && msg.contains("localizer.onnxruntime"),
            "{msg}"
        );
        assert!(
            msg.contains("ORT_DYLIB_PATH") && msg.contains("scripts/setup.sh"),
            "says how to install or point at the library: {msg}"
        );
    }
}
