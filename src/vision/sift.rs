//! The SIFT localizer of the SIFT paper, done carefully.
//!
//! A model database of single top-view snapshots, one per class
//! (`models/sift/<class>.png`). Model convention: the object's top face is
//! centred in the snapshot (the model centre is the picture centre,
//! `((w-1)/2, (h-1)/2)`), its long axis along `+u`.
//!
//! Start-up: SIFT keypoints and descriptors of every model, once, into one
//! matcher database (exact brute force by default: with a few hundred model
//! descriptors it is twice as fast as a FLANN kd-tree here and exact; FLANN is
//! the option for large databases). Per frame: SIFT of the frame, 2-NN matching of each
//! frame descriptor against the database with Lowe's ratio test, then per
//! class: RANSAC homography, least squares on its inliers, the model centre
//! and axis mapped through it (centre, angle), and the SIFT paper's centre
//! (midpoint of max and min x and y of the matched frame keypoints, here of
//! the instance's inliers). An instance is only reported with at least
//! `min_inliers` inliers and a plausible homography (orientation preserved,
//! moderate scale and skew), so nothing is reported that is not there; the
//! inliers are then removed and the class searched again for more instances.

use std::path::{Path, PathBuf};

use opencv::calib3d;
use opencv::core::{DMatch, KeyPoint, Mat, MatTraitConst, Point, Point2d, Ptr, Scalar, Vector};
use opencv::features2d::{BFMatcher, FlannBasedMatcher, SIFT};
use opencv::imgproc;
use opencv::prelude::*;

use super::source::read_bgr;
use super::{Detection, Frame, Localizer, Method, VisionError, angle_of_px};

/// A plane-to-plane map, row-major (`apply_h`).
pub type Homography = [[f64; 3]; 3];

/// RANSAC's iterations and confidence, for the homography and its
/// similarity fallback alike.
const RANSAC_ITERS: usize = 2000;
const RANSAC_CONFIDENCE: f64 = 0.995;

/// Settings of the SIFT localizer.
#[derive(Debug, Clone, PartialEq)]
pub struct SiftOptions {
    /// Lowe's ratio: keep a match if nearest < ratio * second nearest
    pub ratio: f64,
    /// fewest homography inliers for a detection
    pub min_inliers: usize,
    /// RANSAC reprojection threshold (px)
    pub ransac_px: f64,
    /// most instances of one class in a frame
    pub max_instances: usize,
    /// nearest-neighbour search: exact brute force, or a FLANN kd-tree
    pub matcher: MatcherKind,
    /// FLANN kd-tree checks per query (more: exacter, slower)
    pub flann_checks: i32,
    /// SIFT contrast threshold (OpenCV default 0.04)
    pub contrast_threshold: f64,
}

impl Default for SiftOptions {
    fn default() -> Self {
        SiftOptions {
            ratio: 0.8,
            min_inliers: 10,
            ransac_px: 3.0,
            max_instances: 4,
            matcher: MatcherKind::Brute,
            flann_checks: 64,
            contrast_threshold: 0.04,
        }
    }
}

impl SiftOptions {
    /// The config's `[localizer]` SIFT settings.
    pub fn from_config(cfg: &crate::config::CellConfig) -> SiftOptions {
        SiftOptions {
            ratio: cfg.localizer.sift_ratio,
            min_inliers: cfg.localizer.sift_min_inliers as usize,
            ..SiftOptions::default()
        }
    }
}

/// How frame descriptors find their two nearest model descriptors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MatcherKind {
    /// exact (OpenCV `BFMatcher`, L2)
    Brute,
    /// approximate (OpenCV `FlannBasedMatcher`, 4 kd-trees)
    Flann,
}

enum Matcher {
    Brute(BFMatcher),
    Flann(FlannBasedMatcher),
}

impl Matcher {
    fn knn2(&mut self, desc: &Mat, out: &mut Vector<Vector<DMatch>>) -> opencv::Result<()> {
        let none = opencv::core::no_array();
        match self {
            Matcher::Brute(m) => m.knn_match(desc, out, 2, &none, false),
            Matcher::Flann(m) => m.knn_match(desc, out, 2, &none, false),
        }
    }
}

/// One class's snapshot with its keypoints and descriptors.
pub struct SiftModel {
    pub class: String,
    pub path: PathBuf,
    pub width_px: i32,
    pub height_px: i32,
    /// model keypoint positions (px in the snapshot)
    pub points: Vec<[f32; 2]>,
    /// bounding box of the keypoints `[u0, v0, u1, v1]` (px): where the object is
    pub extent: [f64; 4],
    /// the part's long axis in the snapshot (deg, module convention): 0 by
    /// the `+u` convention, or what the snapshot's axis file says
    pub axis_deg: f64,
    descriptors: Mat,
}

impl std::fmt::Debug for SiftModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SiftModel")
            .field("class", &self.class)
            .field("path", &self.path)
            .field("keypoints", &self.points.len())
            .finish()
    }
}

/// OpenCV 4.6's SIFT reports keypoints 0.25 px right of and below where they
/// are (its doubled first octave is resampled with a half-pixel shift; fixed
/// in later OpenCV by `enable_precise_upscale`). Measured here on `box.png`
/// against its exact 180-degree rotation: the mean shift is 0.2497 px. The
/// shift cancels in a pure translation but not under rotation, so it is
/// taken off every keypoint.
pub const SIFT_OFFSET_PX: f32 = 0.25;

fn new_sift(opts: &SiftOptions) -> Result<Ptr<SIFT>, VisionError> {
    SIFT::create(0, 3, opts.contrast_threshold, 10.0, 1.6).map_err(VisionError::cv("SIFT create"))
}

/// An 8-bit grey copy of a BGR (or already grey) picture.
pub(crate) fn grey(image: &Mat) -> Result<Mat, VisionError> {
    if image.channels() == 1 {
        return image.try_clone().map_err(VisionError::cv("clone"));
    }
    let mut g = Mat::default();
    imgproc::cvt_color_def(image, &mut g, imgproc::COLOR_BGR2GRAY)
        .map_err(VisionError::cv("cvtColor"))?;
    Ok(g)
}

fn detect(sift: &mut Ptr<SIFT>, image: &Mat) -> Result<(Vector<KeyPoint>, Mat), VisionError> {
    let g = grey(image)?;
    let mut kps = Vector::new();
    let mut desc = Mat::default();
    sift.detect_and_compute(&g, &opencv::core::no_array(), &mut kps, &mut desc, false)
        .map_err(VisionError::cv("SIFT detectAndCompute"))?;
    Ok((kps, desc))
}

impl SiftModel {
    /// A model from a snapshot picture (object centred, long axis along +u).
    pub fn from_image(
        class: &str,
        image: &Mat,
        path: &Path,
        opts: &SiftOptions,
    ) -> Result<SiftModel, VisionError> {
        let mut sift = new_sift(opts)?;
        let (kps, desc) = detect(&mut sift, image)?;
        if kps.len() < opts.min_inliers.max(4) {
            return Err(VisionError::Model {
                name: class.into(),
                path: path.to_path_buf(),
                reason: format!(
                    "only {} SIFT keypoints; the snapshot needs texture (at least {})",
                    kps.len(),
                    opts.min_inliers.max(4)
                ),
            });
        }
        let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for k in kps.iter() {
            let p = k.pt();
            u0 = u0.min(p.x as f64);
            v0 = v0.min(p.y as f64);
            u1 = u1.max(p.x as f64);
            v1 = v1.max(p.y as f64);
        }
        Ok(SiftModel {
            class: class.into(),
            path: path.to_path_buf(),
            width_px: image.cols(),
            height_px: image.rows(),
            extent: [u0, v0, u1, v1],
            axis_deg: 0.0,
            points: kps
                .iter()
                .map(|k| [k.pt().x - SIFT_OFFSET_PX, k.pt().y - SIFT_OFFSET_PX])
                .collect(),
            descriptors: desc,
        })
    }

    /// A model from a snapshot file.
    pub fn load(class: &str, path: &Path, opts: &SiftOptions) -> Result<SiftModel, VisionError> {
        let m = read_bgr(path).map_err(|e| VisionError::Model {
            name: class.into(),
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        let mut model = SiftModel::from_image(class, &m, path, opts)?;
        if let Some(a) = read_snapshot_axis(path)? {
            model.axis_deg = a;
        }
        Ok(model)
    }

    /// The model centre (px in the snapshot).
    pub fn centre_px(&self) -> [f64; 2] {
        [
            (self.width_px as f64 - 1.0) / 2.0,
            (self.height_px as f64 - 1.0) / 2.0,
        ]
    }

    /// Number of model keypoints.
    pub fn keypoints(&self) -> usize {
        self.points.len()
    }
}

/// Load the database folder: `<dir>/<class>.png` for each class name given.
/// A missing snapshot is a [`VisionError::Model`] naming the file and the setting.
pub fn load_database(
    dir: &Path,
    classes: &[String],
    opts: &SiftOptions,
) -> Result<Vec<SiftModel>, VisionError> {
    let mut out = Vec::new();
    for c in classes {
        let p = dir.join(format!("{c}.png"));
        if !p.is_file() {
            return Err(VisionError::Model {
                name: c.clone(),
                path: p,
                reason: "no snapshot (setting `localizer.sift_models`; make one with `pickcell sift-model`)"
                    .into(),
            });
        }
        out.push(SiftModel::load(c, &p, opts)?);
    }
    Ok(out)
}

/// A detection with what the annotation needs.
#[derive(Debug, Clone)]
pub struct SiftHit {
    pub detection: Detection,
    /// model index
    pub model: usize,
    /// the inlier frame keypoints (px)
    pub inlier_px: Vec<[f64; 2]>,
    /// the model's outline (picture corners) mapped into the frame (px)
    pub outline_px: [[f64; 2]; 4],
    /// model -> frame homography, row by row
    pub homography: Homography,
    /// the box around the model's keypoints (the object) mapped into the frame (px)
    pub extent_px: [[f64; 2]; 4],
}

/// Is `p` inside the convex quadrilateral `q` (either winding)?
fn inside(q: &[[f64; 2]; 4], p: [f64; 2]) -> bool {
    let mut sign = 0.0f64;
    for i in 0..4 {
        let a = q[i];
        let b = q[(i + 1) % 4];
        let cr = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
        if cr != 0.0 {
            if sign == 0.0 {
                sign = cr.signum();
            } else if cr.signum() != sign {
                return false;
            }
        }
    }
    true
}

/// Timing of the last `locate` call (ms).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SiftTiming {
    pub detect_ms: f64,
    pub match_ms: f64,
    pub fit_ms: f64,
    pub keypoints: usize,
}

/// The SIFT localizer over a model database.
pub struct SiftLocalizer {
    pub opts: SiftOptions,
    models: Vec<SiftModel>,
    sift: Ptr<SIFT>,
    matcher: Matcher,
    /// for each database descriptor row: (model index, keypoint index)
    owner: Vec<(usize, usize)>,
    pub last_timing: SiftTiming,
}

impl std::fmt::Debug for SiftLocalizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SiftLocalizer")
            .field("opts", &self.opts)
            .field("models", &self.models)
            .finish()
    }
}

/// A 3x3 homography, or a 2x3 affine map (its last row then `0 0 1`), as an array.
fn h_to_array(h: &Mat) -> Result<Homography, VisionError> {
    let rows = h.rows();
    if !(rows == 2 || rows == 3) || h.cols() != 3 {
        return Err(VisionError::Compute {
            what: "SIFT registration".into(),
            reason: format!("a {rows}x{} map, not 2x3 or 3x3", h.cols()),
        });
    }
    let mut a = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
    for (r, row) in a.iter_mut().enumerate().take(rows as usize) {
        for (c, v) in row.iter_mut().enumerate() {
            *v = *h
                .at_2d::<f64>(r as i32, c as i32)
                .map_err(VisionError::cv("homography"))?;
        }
    }
    Ok(a)
}

/// Map a point through a homography.
pub fn apply_h(h: &Homography, p: [f64; 2]) -> [f64; 2] {
    let x = h[0][0] * p[0] + h[0][1] * p[1] + h[0][2];
    let y = h[1][0] * p[0] + h[1][1] * p[1] + h[1][2];
    let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    [x / w, y / w]
}

/// Is a model -> frame homography a plausible view of a flat object?
/// Orientation kept (no mirror), scale between 1/4 and 4, limited skew and
/// perspective, and the outline convex.
fn plausible(h: &Homography, w: f64, hgt: f64) -> bool {
    let corners = [[0.0, 0.0], [w, 0.0], [w, hgt], [0.0, hgt]];
    let q: Vec<[f64; 2]> = corners.iter().map(|&c| apply_h(h, c)).collect();
    if q.iter().any(|p| !p[0].is_finite() || !p[1].is_finite()) {
        return false;
    }
    // convex with consistent winding (same sign as the model's: positive in image coordinates)
    let mut signs = [0.0; 4];
    for i in 0..4 {
        let a = q[i];
        let b = q[(i + 1) % 4];
        let c = q[(i + 2) % 4];
        signs[i] = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
    }
    if !signs.iter().all(|&s| s > 0.0) {
        return false;
    }
    let area: f64 = (0..4)
        .map(|i| {
            let a = q[i];
            let b = q[(i + 1) % 4];
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0;
    let scale2 = area / (w * hgt);
    if !(1.0 / 16.0..=16.0).contains(&scale2) {
        return false;
    }
    // side length ratios against the model's (skew / strong perspective)
    let len = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    let top = len(q[0], q[1]) / w;
    let bottom = len(q[3], q[2]) / w;
    let left = len(q[0], q[3]) / hgt;
    let right = len(q[1], q[2]) / hgt;
    let r = [top / bottom, left / right, top / left, bottom / right];
    r.iter().all(|&x| (0.5..=2.0).contains(&x))
}

impl SiftLocalizer {
    /// A localizer over already loaded models (descriptors indexed now, once).
    pub fn new(models: Vec<SiftModel>, opts: SiftOptions) -> Result<SiftLocalizer, VisionError> {
        let cv = VisionError::cv;
        if models.is_empty() {
            return Err(VisionError::Setting {
                key: "localizer.sift_models".into(),
                reason: "no SIFT models".into(),
            });
        }
        if !(opts.ratio > 0.0 && opts.ratio <= 1.0) {
            return Err(VisionError::Setting {
                key: "localizer.sift_ratio".into(),
                reason: format!("must be in (0, 1], got {}", opts.ratio),
            });
        }
        if opts.min_inliers < 4 {
            return Err(VisionError::Setting {
                key: "localizer.sift_min_inliers".into(),
                reason: "must be at least 4".into(),
            });
        }
        let mut all = Mat::default();
        let mut owner = Vec::new();
        let mut parts: Vector<Mat> = Vector::new();
        for (mi, m) in models.iter().enumerate() {
            parts.push(m.descriptors.clone());
            for k in 0..m.points.len() {
                owner.push((mi, k));
            }
        }
        opencv::core::vconcat(&parts, &mut all).map_err(cv("vconcat"))?;
        let mut train: Vector<Mat> = Vector::new();
        train.push(all);
        let matcher = match opts.matcher {
            MatcherKind::Brute => {
                let mut m =
                    BFMatcher::new(opencv::core::NORM_L2, false).map_err(cv("BFMatcher"))?;
                m.add(&train).map_err(cv("BFMatcher add"))?;
                m.train().map_err(cv("BFMatcher train"))?;
                Matcher::Brute(m)
            }
            MatcherKind::Flann => {
                let index = Ptr::new(
                    opencv::flann::KDTreeIndexParams::new(4).map_err(cv("FLANN index params"))?,
                )
                .into();
                let search = Ptr::new(
                    opencv::flann::SearchParams::new_1(opts.flann_checks, 0.0, true)
                        .map_err(cv("FLANN search params"))?,
                );
                let mut m = FlannBasedMatcher::new(&index, &search).map_err(cv("FLANN matcher"))?;
                opencv::features2d::FlannBasedMatcherTrait::add(&mut m, &train)
                    .map_err(cv("FLANN add"))?;
                opencv::features2d::FlannBasedMatcherTrait::train(&mut m)
                    .map_err(cv("FLANN train"))?;
                Matcher::Flann(m)
            }
        };
        Ok(SiftLocalizer {
            sift: new_sift(&opts)?,
            opts,
            models,
            matcher,
            owner,
            last_timing: SiftTiming::default(),
        })
    }

    /// The localizer the config asks for: the snapshots in `localizer.sift_models`
    /// (relative paths from `root`) for every class, with the config's ratio and
    /// minimum inlier count.
    pub fn from_config(
        cfg: &crate::config::CellConfig,
        root: &Path,
    ) -> Result<SiftLocalizer, VisionError> {
        let opts = SiftOptions::from_config(cfg);
        let names: Vec<String> = cfg.classes.iter().map(|c| c.name.clone()).collect();
        let dir = root.join(&cfg.localizer.sift_models);
        SiftLocalizer::new(load_database(&dir, &names, &opts)?, opts)
    }

    /// The models, in database order.
    pub fn models(&self) -> &[SiftModel] {
        &self.models
    }

    /// Locate with the details needed for annotation.
    pub fn locate_detailed(&mut self, image: &Mat) -> Result<Vec<SiftHit>, VisionError> {
        let cv = VisionError::cv;
        let t0 = std::time::Instant::now();
        let (kps, desc) = detect(&mut self.sift, image)?;
        let t1 = std::time::Instant::now();
        let mut hits = Vec::new();
        let mut timing = SiftTiming {
            detect_ms: (t1 - t0).as_secs_f64() * 1e3,
            keypoints: kps.len(),
            ..SiftTiming::default()
        };
        if kps.len() < 4 {
            self.last_timing = timing;
            return Ok(hits);
        }
        let mut knn: Vector<Vector<DMatch>> = Vector::new();
        self.matcher.knn2(&desc, &mut knn).map_err(cv("knnMatch"))?;
        // per model: (frame point, model point)
        let mut per_model: Vec<Vec<([f64; 2], [f64; 2])>> = vec![Vec::new(); self.models.len()];
        for m in knn.iter() {
            if m.len() < 2 {
                continue;
            }
            let (a, b) = (
                m.get(0).map_err(cv("match"))?,
                m.get(1).map_err(cv("match"))?,
            );
            if (a.distance as f64) >= self.opts.ratio * b.distance as f64 {
                continue;
            }
            let Some(&(mi, ki)) = self.owner.get(a.train_idx as usize) else {
                continue;
            };
            let Ok(kp) = kps.get(a.query_idx as usize) else {
                continue;
            };
            let mp = self.models[mi].points[ki];
            per_model[mi].push((
                [
                    (kp.pt().x - SIFT_OFFSET_PX) as f64,
                    (kp.pt().y - SIFT_OFFSET_PX) as f64,
                ],
                [mp[0] as f64, mp[1] as f64],
            ));
        }
        let t2 = std::time::Instant::now();
        timing.match_ms = (t2 - t1).as_secs_f64() * 1e3;
        for (mi, mut pairs) in per_model.into_iter().enumerate() {
            for _ in 0..self.opts.max_instances {
                if pairs.len() < self.opts.min_inliers {
                    break;
                }
                match self.fit(mi, &pairs)? {
                    None => break,
                    Some((hit, inlier_mask)) => {
                        pairs = pairs
                            .into_iter()
                            .zip(inlier_mask)
                            .filter(|(_, inl)| !inl)
                            .map(|(p, _)| p)
                            .collect();
                        // the same object found again from its leftover matches
                        let c = hit.detection.center_px;
                        let again = hits
                            .iter()
                            .any(|h: &SiftHit| h.model == mi && inside(&h.extent_px, c));
                        if !again {
                            hits.push(hit);
                        }
                    }
                }
            }
        }
        timing.fit_ms = t2.elapsed().as_secs_f64() * 1e3;
        self.last_timing = timing;
        Ok(hits)
    }

    /// A similarity (turn, scale, shift) from snapshot to frame fitted to
    /// homography inliers `ins` (RANSAC, then refined on its own inliers), as
    /// a homography, with which of `ins` it keeps; `None` when it keeps
    /// fewer than `min_inliers`.
    fn similarity(
        &self,
        ins: &[&([f64; 2], [f64; 2])],
    ) -> Result<Option<(Homography, Vec<bool>)>, VisionError> {
        let cv = VisionError::cv;
        let (src, dst) = point_mats(ins.iter().copied())?;
        let mut mask = Mat::default();
        let a = calib3d::estimate_affine_partial_2d(
            &src,
            &dst,
            &mut mask,
            calib3d::RANSAC,
            self.opts.ransac_px,
            RANSAC_ITERS,
            RANSAC_CONFIDENCE,
            10,
        )
        .map_err(cv("estimateAffinePartial2D"))?;
        if a.empty() {
            return Ok(None);
        }
        let keep = mask_flags(&mask, ins.len())?;
        if keep.iter().filter(|&&k| k).count() < self.opts.min_inliers {
            return Ok(None);
        }
        Ok(Some((h_to_array(&a)?, keep)))
    }

    /// One instance of model `mi` among `pairs` (frame px, model px).
    fn fit(
        &self,
        mi: usize,
        pairs: &[([f64; 2], [f64; 2])],
    ) -> Result<Option<(SiftHit, Vec<bool>)>, VisionError> {
        let cv = VisionError::cv;
        let model = &self.models[mi];
        let (src, dst) = point_mats(pairs.iter())?;
        let mut mask = Mat::default();
        let h = calib3d::find_homography_ext(
            &src,
            &dst,
            calib3d::RANSAC,
            self.opts.ransac_px,
            &mut mask,
            RANSAC_ITERS as i32,
            RANSAC_CONFIDENCE,
        )
        .map_err(cv("findHomography"))?;
        if h.empty() {
            return Ok(None);
        }
        let inl = mask_flags(&mask, pairs.len())?;
        let n_in = inl.iter().filter(|&&b| b).count();
        if n_in < self.opts.min_inliers {
            return Ok(None);
        }
        // least squares on the inliers
        let mut ins: Vec<&([f64; 2], [f64; 2])> = pairs
            .iter()
            .zip(&inl)
            .filter(|(_, b)| **b)
            .map(|(p, _)| p)
            .collect();
        let (src_in, dst_in) = point_mats(ins.iter().copied())?;
        let h_ls =
            calib3d::find_homography(&src_in, &dst_in, &mut opencv::core::no_array(), 0, 3.0)
                .map_err(cv("findHomography"))?;
        let h = if h_ls.empty() { h } else { h_ls };
        let mut ha = h_to_array(&h)?;
        let (w, hh) = (model.width_px as f64, model.height_px as f64);
        let mut method = Method::SiftHomography;
        if !plausible(&ha, w, hh) {
            // Inliers bunched on one part of the snapshot (the rest hidden,
            // or without texture) leave the homography's perspective free:
            // its corners fly off though it maps the inliers well. Seen from
            // above, a part on the table is a turned, scaled copy of its
            // snapshot, which two points already fix.
            match self.similarity(&ins)? {
                Some((s, keep)) if plausible(&s, w, hh) => {
                    ha = s;
                    method = Method::SiftSimilarity;
                    ins = ins
                        .into_iter()
                        .zip(keep)
                        .filter(|(_, k)| *k)
                        .map(|(p, _)| p)
                        .collect();
                }
                _ => {
                    tracing::debug!(class = %model.class, inliers = n_in, "implausible homography rejected");
                    return Ok(None);
                }
            }
        }
        let n_in = ins.len();
        let c = model.centre_px();
        let centre = apply_h(&ha, c);
        // the model's axis: +u, or the snapshot's measured axis
        let (sa, ca) = model.axis_deg.to_radians().sin_cos();
        let a = apply_h(&ha, [c[0] + 10.0 * ca, c[1] - 10.0 * sa]);
        let b = apply_h(&ha, [c[0] - 10.0 * ca, c[1] + 10.0 * sa]);
        let angle = angle_of_px(a[0] - b[0], a[1] - b[1]);
        let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in &ins {
            u0 = u0.min(p.0[0]);
            u1 = u1.max(p.0[0]);
            v0 = v0.min(p.0[1]);
            v1 = v1.max(p.0[1]);
        }
        let outline = [
            [0.0, 0.0],
            [w - 1.0, 0.0],
            [w - 1.0, hh - 1.0],
            [0.0, hh - 1.0],
        ]
        .map(|p| apply_h(&ha, p));
        let [x0, y0, x1, y1] = model.extent;
        let extent = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]].map(|p| apply_h(&ha, p));
        let detection = Detection {
            class: model.class.clone(),
            center_px: centre,
            angle_deg: angle,
            score: n_in as f64 / pairs.len() as f64,
            method,
            center_minmax_px: Some([(u0 + u1) / 2.0, (v0 + v1) / 2.0]),
            inliers: Some(n_in),
        };
        Ok(Some((
            SiftHit {
                detection,
                model: mi,
                inlier_px: ins.iter().map(|p| p.0).collect(),
                outline_px: outline,
                homography: ha,
                extent_px: extent,
            },
            inl,
        )))
    }
}

/// Snapshot points and frame points of (frame px, model px) pairs, as
/// OpenCV point lists.
fn point_mats<'a>(
    pairs: impl ExactSizeIterator<Item = &'a ([f64; 2], [f64; 2])> + Clone,
) -> Result<(Mat, Mat), VisionError> {
    let cv = VisionError::cv;
    let src = Mat::from_exact_iter(pairs.clone().map(|p| Point2d::new(p.1[0], p.1[1])))
        .map_err(cv("points"))?;
    let dst =
        Mat::from_exact_iter(pairs.map(|p| Point2d::new(p.0[0], p.0[1]))).map_err(cv("points"))?;
    Ok((src, dst))
}

/// A RANSAC inlier mask of `n` points as flags.
fn mask_flags(mask: &Mat, n: usize) -> Result<Vec<bool>, VisionError> {
    (0..n)
        .map(|i| Ok(*mask.at::<u8>(i as i32).map_err(VisionError::cv("mask"))? != 0))
        .collect()
}

impl Localizer for SiftLocalizer {
    fn locate(&mut self, frame: &Frame) -> Result<Vec<Detection>, VisionError> {
        Ok(self
            .locate_detailed(&frame.image)?
            .into_iter()
            .map(|h| h.detection)
            .collect())
    }
}

/// Draw detections on a copy of `image`: inlier keypoints, the object's extent,
/// centre (homography: cross; min/max: circle), long axis and class.
pub fn annotate(image: &Mat, hits: &[SiftHit]) -> Result<Mat, VisionError> {
    let cv = VisionError::cv;
    let mut out = image.try_clone().map_err(cv("clone"))?;
    let pt = |p: [f64; 2]| Point::new(p[0].round() as i32, p[1].round() as i32);
    let palette = [
        Scalar::new(0.0, 255.0, 0.0, 0.0),
        Scalar::new(0.0, 200.0, 255.0, 0.0),
        Scalar::new(255.0, 100.0, 0.0, 0.0),
        Scalar::new(255.0, 0.0, 255.0, 0.0),
        Scalar::new(0.0, 0.0, 255.0, 0.0),
        Scalar::new(255.0, 255.0, 0.0, 0.0),
        Scalar::new(128.0, 255.0, 128.0, 0.0),
    ];
    for h in hits {
        let col = palette[h.model % palette.len()];
        for p in &h.inlier_px {
            imgproc::circle(&mut out, pt(*p), 2, col, 1, imgproc::LINE_AA, 0)
                .map_err(cv("draw"))?;
        }
        for i in 0..4 {
            imgproc::line(
                &mut out,
                pt(h.extent_px[i]),
                pt(h.extent_px[(i + 1) % 4]),
                col,
                1,
                imgproc::LINE_AA,
                0,
            )
            .map_err(cv("draw"))?;
        }
        if let Some(m) = h.detection.center_minmax_px {
            imgproc::circle(
                &mut out,
                pt(m),
                5,
                Scalar::new(255.0, 0.0, 0.0, 0.0),
                1,
                imgproc::LINE_AA,
                0,
            )
            .map_err(cv("draw"))?;
        }
        let label = format!(
            "{} {:.0}deg n={}",
            h.detection.class,
            h.detection.angle_deg,
            h.detection.inliers.unwrap_or(0)
        );
        crate::vision::draw::pose(&mut out, &h.detection, &label)?;
    }
    Ok(out)
}

/// The file beside a snapshot that records its long axis, when the axis is
/// not `+u`: `<class>.toml` with `axis_deg = A` (module convention).
pub fn snapshot_axis_file(snapshot: &Path) -> PathBuf {
    snapshot.with_extension("toml")
}

/// The axis a snapshot's axis file gives (`None` without one).
pub fn read_snapshot_axis(snapshot: &Path) -> Result<Option<f64>, VisionError> {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct AxisFile {
        axis_deg: f64,
        #[serde(default)]
        #[allow(dead_code)]
        made_by: Option<String>,
    }
    let file = snapshot_axis_file(snapshot);
    if !file.is_file() {
        return Ok(None);
    }
    let bad = |key: &str, reason: String| VisionError::Calibration {
        file: file.clone(),
        key: key.into(),
        reason,
    };
    let text = std::fs::read_to_string(&file).map_err(|e| bad("", format!("cannot read: {e}")))?;
    let a: AxisFile = toml::from_str(&text).map_err(|e| bad("", e.message().to_string()))?;
    if !a.axis_deg.is_finite() || a.axis_deg.abs() > 180.0 {
        return Err(bad(
            "axis_deg",
            format!("must be within [-180, 180], got {}", a.axis_deg),
        ));
    }
    Ok(Some(a.axis_deg))
}

/// Record a snapshot's axis beside it (`None`: the `+u` convention holds;
/// any old axis file is removed, so it cannot outlive its snapshot).
pub fn write_snapshot_axis(
    snapshot: &Path,
    axis_deg: Option<f64>,
    made_by: &str,
) -> Result<(), VisionError> {
    let file = snapshot_axis_file(snapshot);
    let err = |e: std::io::Error| VisionError::Calibration {
        file: file.clone(),
        key: String::new(),
        reason: format!("cannot write: {e}"),
    };
    match axis_deg {
        None => match std::fs::remove_file(&file) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(err(e)),
            _ => Ok(()),
        },
        Some(a) => std::fs::write(
            &file,
            format!(
                "# the part's long axis in {} (deg, counter-clockwise on screen from +u)\n\
                 # made by: {made_by}\naxis_deg = {a}\n",
                snapshot.display()
            ),
        )
        .map_err(err),
    }
}

/// Where the long axis of a part lying at `table_angle_deg` on the table
/// (its top at `z_cm`, seen at `centre_px`) points in a picture of it, through
/// the calibration: the image direction of that table direction there (deg,
/// module convention). `turned`: the snapshot was turned a quarter
/// counter-clockwise, as [`snapshot_from_rect`] does with a tall rectangle.
pub fn snapshot_axis_deg(
    map: &crate::vision::calibration::TableMap,
    centre_px: [f64; 2],
    z_cm: f64,
    table_angle_deg: f64,
    turned: bool,
) -> Option<f64> {
    let c = map.px_to_table_at(centre_px, z_cm)?;
    let (s, co) = table_angle_deg.to_radians().sin_cos();
    let d = 2.0;
    let p = map.project([c[0] + d * co, c[1] + d * s, z_cm])?;
    let q = map.project([c[0] - d * co, c[1] - d * s, z_cm])?;
    let a = angle_of_px(p[0] - q[0], p[1] - q[1]) + if turned { 90.0 } else { 0.0 };
    Some(super::wrap_deg(a))
}

/// Cut a model snapshot out of a picture: the rectangle `[x, y, w, h]` (px)
/// around the object, turned so that its longer side runs along `+u`
/// (the model convention: centred, long axis along +u).
pub fn snapshot_from_rect(image: &Mat, rect: [i32; 4]) -> Result<Mat, VisionError> {
    let cv = VisionError::cv;
    let [x, y, w, h] = rect;
    let past = |a: i32, b: i32, n: i32| i64::from(a) + i64::from(b) > i64::from(n);
    if x < 0 || y < 0 || w <= 0 || h <= 0 || past(x, w, image.cols()) || past(y, h, image.rows()) {
        return Err(VisionError::Setting {
            key: "--rect".into(),
            reason: format!(
                "{x},{y},{w},{h} is not inside the {}x{} picture",
                image.cols(),
                image.rows()
            ),
        });
    }
    let roi = Mat::roi(image, opencv::core::Rect::new(x, y, w, h)).map_err(cv("roi"))?;
    let roi = roi.try_clone().map_err(cv("roi"))?;
    if h > w {
        let mut r = Mat::default();
        opencv::core::rotate(&roi, &mut r, opencv::core::ROTATE_90_COUNTERCLOCKWISE)
            .map_err(cv("rotate"))?;
        return Ok(r);
    }
    Ok(roi)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ID: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    #[test]
    fn plausible_views_of_a_flat_object() {
        assert!(plausible(&ID, 320.0, 240.0));
        // rotated by 120 degrees and scaled by 0.7: still a view of the object
        let (s, c) = (120f64.to_radians().sin(), 120f64.to_radians().cos());
        let r = [
            [0.7 * c, -0.7 * s, 300.0],
            [0.7 * s, 0.7 * c, 200.0],
            [0.0, 0.0, 1.0],
        ];
        assert!(plausible(&r, 320.0, 240.0));
        // a mirror image is not
        let m = [[-1.0, 0.0, 320.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(!plausible(&m, 320.0, 240.0));
        // nor a 6x blow-up, nor a collapse to a sliver
        let big = [[6.0, 0.0, 0.0], [0.0, 6.0, 0.0], [0.0, 0.0, 1.0]];
        assert!(!plausible(&big, 320.0, 240.0));
        let sliver = [[1.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 1.0]];
        assert!(!plausible(&sliver, 320.0, 240.0));
    }

    #[test]
    fn point_in_quad() {
        let q = [[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [0.0, 5.0]];
        assert!(inside(&q, [5.0, 2.0]));
        assert!(!inside(&q, [11.0, 2.0]));
        let r = [q[3], q[2], q[1], q[0]];
        assert!(inside(&r, [5.0, 2.0]));
        assert!(!inside(&r, [5.0, -1.0]));
    }

    #[test]
    fn homography_maps_points() {
        let h = [[2.0, 0.0, 5.0], [0.0, 2.0, -3.0], [0.0, 0.0, 1.0]];
        assert_eq!(apply_h(&h, [1.0, 1.0]), [7.0, -1.0]);
        let p = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.001, 0.0, 1.0]];
        let q = apply_h(&p, [100.0, 50.0]);
        assert!((q[0] - 100.0 / 1.1).abs() < 1e-9 && (q[1] - 50.0 / 1.1).abs() < 1e-9);
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(matches!(
            SiftLocalizer::new(Vec::new(), SiftOptions::default()),
            Err(VisionError::Setting { .. })
        ));
    }
}
