//! Pose refinement: a coarse detection (the U-Net's centre and angle) made
//! precise by aligning the class's snapshot with the frame (docs/unet.md,
//! "Refinement").
//!
//! The U-Net's circles sit about 0.16 px (of its 288x288 image) off, which
//! over a lever of 10 - 17 px is half a degree. The frame holds more than
//! that: the part's printed top is texture that pins its pose far better.
//! Per detection:
//! 1. a patch around the coarse centre, as big as the part turned to the
//!    coarse angle plus the farthest kept move, is resampled from the frame
//!    into *undistorted* pixels (the camera calibration): a straight part's
//!    axis is straight there, so an affine warp describes the part; only
//!    the frame's pixels the patch reads are made grey;
//! 2. OpenCV's ECC alignment (`findTransformECC`, affine, Evangelidis and
//!    Psarakis 2008) of the patch with the snapshot, over the snapshot's
//!    object pixels only (its mask, eroded by `erode_px` so that edges and
//!    the part's visible sides do not count); started from the coarse pose
//!    or, for a part that looks the same after a half turn, from the turned
//!    pose if the snapshot matches better there before any alignment: the
//!    network cannot tell the ends apart, the print can. Both starts are
//!    aligned only when they match within `FLIP_MARGIN` (or the first does
//!    not converge), and then the higher correlation wins;
//! 3. the snapshot's centre and the two ends of its long axis are mapped
//!    back through the warp and the lens distortion to frame pixels (the axis
//!    from the outline's second moments: `+u` for a snapshot that keeps the
//!    convention, and within about 0.2 deg of the truth for one a little
//!    askew);
//!    the angle is that of the centre-to-end chord, to the end whose angle is
//!    in (-90, 90] for a symmetric class (the labels' rule,
//!    [`crate::vision::canonical_end`]), so it means what a label
//!    means also where the lens bends the axis.
//!
//! A refinement is kept only when it converged, its correlation reaches
//! `min_correlation`, and it moved the centre at most `max_shift_px` and the
//! angle at most `max_turn_deg`; otherwise the coarse detection stands
//! (an occluded or unknown-looking part is not made worse). With `from_end`,
//! a whole snapshot that matches below `min_correlation` is followed by each
//! of its two end halves (cut across the long axis at the centroid) aligned
//! alone from the same starts: a part with one end under something shows
//! the other, and the better end, if it reaches `min_correlation`, gives
//! the pose under the same bounds. An alignment
//! that converged with a correlation below `reject_below`, or (with that
//! bound set) one that converged from no start at all, says the network
//! saw something that does not look like the part at all: the detection is
//! rejected (on the judging photographs such detections were nearly all
//! false ones, docs/surfaces.md).
//!
//! The snapshots are the SIFT database's (`models/sift/<class>.png`: the part
//! alone on black, centred, long axis along `+u`, at the scene's scale); the
//! part is the largest bright blob of its snapshot, so specks on the black do
//! not count.

use std::path::{Path, PathBuf};

use opencv::core::{self, Mat, MatTraitConst, MatTraitConstManual, MatTraitManual};
use opencv::core::{Point, Scalar, Size, TermCriteria};
use opencv::{imgproc, video};

use crate::vision::calibration::CameraCalibration;
use crate::vision::canonical_end;
use crate::vision::sift::grey;
use crate::vision::source::read_bgr;
use crate::vision::{VisionError, angle_diff_deg, angle_of_px};

/// A refinement that moves the network's centre farther than this (frame
/// px) is not the same fit: the network's pose stands, so a part that is
/// hidden or does not look like its snapshot is no worse than without the
/// refinement. Issue 18 asks for 1 px and 2 deg; with today's network
/// (0.6 deg mean, up to 3 deg off on the held-out carpet) those bounds turn
/// away more good refinements than bad ones: the carpet's refined angle
/// goes from 0.046 to 0.081 deg, photographed tables' from 0.43 to 1.00 deg
/// (docs/surfaces.md). Measured again with the models retrained on
/// photographs (1.2 deg off there): carpet 0.047 -> 0.254 deg, everyday
/// photographs 0.097 -> 0.669 deg. They wait for a network good to 0.3 deg.
pub const MAX_SHIFT_PX: f64 = 4.0;

/// ... or that turns the network's angle farther than this (deg, modulo the
/// class's symmetry).
pub const MAX_TURN_DEG: f64 = 5.0;

/// Of a part that looks alike after a half turn, both starts are aligned
/// only when the snapshot's correlation at one is within this of the
/// other's; otherwise only the better one is. On the tuning sets (seeds 42
/// and 43, 555 detections refined) the better start at the outset was the
/// better one at the end in all but one (which had converged to a
/// correlation of 1.0 from a start at -0.002: a degenerate fit), and two
/// starts were this close.
const FLIP_MARGIN: f64 = 0.1;

/// A search for a part the network painted one circle of
/// ([`PoseRefiner::search`]) aligns the snapshot from this many of its
/// hypotheses, those the snapshot matches best at the outset.
pub const SEARCH_STARTS: usize = 3;

/// A search's alignments stop after this many iterations: one from near
/// the part converges in fewer, one from far runs all and fails.
pub const SEARCH_ITERATIONS: i32 = 12;

/// ... those of them only that the snapshot matches at least this well
/// before any alignment: an alignment from a poor start takes all its
/// iterations and fails.
pub const SEARCH_MIN_START: f64 = 0.15;

/// A snapshot's cells along its axis ([`visible_cells`]; two across).
pub const CELLS_ALONG: usize = 4;

/// A cell matches a part partly covered when its correlation reaches this.
pub const CELL_MIN_CORRELATION: f64 = 0.7;

/// [`PoseRefiner::covers`]: a point this far (px) outside a part's outline
/// still lies on it.
const COVER_MARGIN_PX: f64 = 2.0;

/// The patch holds the snapshot's crop, the farthest a refinement may move
/// it (`max_shift_px`, and `max_turn_deg` at the part's ends) and this many
/// pixels more on each side.
const PATCH_MARGIN_PX: i32 = 2;

/// Settings of the refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineOptions {
    /// the snapshot's object mask is eroded by this many px
    pub erode_px: i32,
    /// ECC iterations at most
    pub iterations: i32,
    /// ECC stops when the correlation grows by less than this
    pub eps: f64,
    /// a refinement is kept only when the correlation reaches this
    pub min_correlation: f64,
    /// ... and the centre moved at most this far (frame px)
    pub max_shift_px: f64,
    /// ... and the angle turned at most this far (deg, modulo the class's symmetry)
    pub max_turn_deg: f64,
    /// below this correlation the detection is not the part: it is
    /// rejected (0: none is)
    pub reject_below: f64,
    /// when the whole snapshot matches below `min_correlation` or does not
    /// converge, align each end half of it alone as well, and refine from
    /// the better end if that reaches `min_correlation`: a part partly
    /// hidden under something
    pub from_end: bool,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            erode_px: 1,
            iterations: 30,
            eps: 1e-3,
            min_correlation: 0.8,
            max_shift_px: MAX_SHIFT_PX,
            max_turn_deg: MAX_TURN_DEG,
            reject_below: 0.0,
            from_end: false,
        }
    }
}

/// One class's snapshot, ready for alignment.
struct Template {
    /// grey, `CV_32F`
    grey: Mat,
    /// `grey` blurred as a patch resized to half size is
    soft: Mat,
    /// object pixels, `CV_8U` (0 / 255), eroded
    mask: Mat,
    /// `mask` cut in two across the long axis at the part's centroid: the
    /// `+axis` end and the other
    ends: [Mat; 2],
    /// `mask` cut into [`CELLS_ALONG`] x 2 cells along and across the axis,
    /// and each cell's pixels; a part partly covered is aligned by the
    /// cells that match ([`visible_cells`])
    cells: Vec<(Mat, i32)>,
    /// snapshot centre (px)
    centre: [f64; 2],
    /// half the object's length along its axis (snapshot px)
    half_len_px: f64,
    /// how far the part reaches from the snapshot's centre along its axis
    /// and across it (px, to the outer edge of its outermost pixels)
    reach_px: [f64; 2],
    /// the snapshot's long axis, a unit vector in its pixels (u right, v
    /// down): `+u` by the convention, measured from the part's outline so
    /// that a snapshot taken a little askew still gives true angles
    axis: [f64; 2],
    symmetry_deg: f64,
}

/// What became of one detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// the refined pose (frame px, degrees) and the alignment's correlation
    Refined {
        center_px: [f64; 2],
        angle_deg: f64,
        correlation: f64,
        /// from one end of the snapshot alone ([`RefineOptions::from_end`]):
        /// the whole matched too poorly, a part partly hidden
        from_end: bool,
    },
    /// the coarse pose stands, and why
    Kept(Kept),
    /// the snapshot aligned with the frame no better than
    /// [`RefineOptions::reject_below`], or (`NaN`) did not converge from any
    /// start, whole or by an end: whatever the network saw, it does not look
    /// like the part
    Rejected { correlation: f64 },
}

/// A part found by [`PoseRefiner::search`]: its pose (frame px, degrees)
/// and the alignment's correlation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Found {
    pub center_px: [f64; 2],
    pub angle_deg: f64,
    pub correlation: f64,
    /// from one end of the snapshot alone
    pub from_end: bool,
}

/// Why a refinement was not used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kept {
    /// the alignment did not converge from any start
    NoConvergence,
    /// it converged to a poor match
    LowCorrelation(f64),
    /// it moved too far from the coarse pose to be the same fit
    Moved { shift_px: f64, turn_deg: f64 },
    /// the class index has no snapshot
    UnknownClass,
}

/// A frame checked for refinement (the camera's size, BGR or grey); each
/// patch is made grey and `CV_32F` from its own part of it only.
pub struct GreyFrame<'a>(&'a Mat);

/// The refiner: the camera calibration and one snapshot per class.
pub struct PoseRefiner {
    camera: CameraCalibration,
    templates: Vec<Template>,
    opts: RefineOptions,
}

impl std::fmt::Debug for PoseRefiner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PoseRefiner")
            .field("classes", &self.templates.len())
            .field("opts", &self.opts)
            .finish()
    }
}

fn cv(op: &str) -> impl Fn(opencv::Error) -> VisionError + '_ {
    VisionError::cv(op)
}

impl Template {
    fn from_image(
        class: &str,
        image: &Mat,
        path: &Path,
        symmetry_deg: f64,
        axis_deg: Option<f64>,
        opts: &RefineOptions,
    ) -> Result<Template, VisionError> {
        let bad = |reason: String| VisionError::Model {
            name: class.into(),
            path: path.to_path_buf(),
            reason,
        };
        let g8 = grey(image)?;
        // the object: everything brighter than the snapshot's black, holes closed
        let mut raw = Mat::default();
        imgproc::threshold(&g8, &mut raw, 8.0, 255.0, imgproc::THRESH_BINARY)
            .map_err(cv("threshold"))?;
        let k5 = imgproc::get_structuring_element_def(imgproc::MORPH_RECT, Size::new(5, 5))
            .map_err(cv("structuring element"))?;
        let mut closed = Mat::default();
        imgproc::morphology_ex_def(&raw, &mut closed, imgproc::MORPH_CLOSE, &k5)
            .map_err(cv("close"))?;
        // the part is the largest bright blob: a speck of noise on the black
        // sheet of a real snapshot is not part of it
        let mut labels = Mat::default();
        let mut stats = Mat::default();
        let mut centroids = Mat::default();
        let count = imgproc::connected_components_with_stats(
            &closed,
            &mut labels,
            &mut stats,
            &mut centroids,
            8,
            core::CV_32S,
        )
        .map_err(cv("connected components"))?;
        // its bounding box and area come with the labels
        let stat = |l: i32, k: i32| -> Result<i32, VisionError> {
            stats.at_2d::<i32>(l, k).copied().map_err(cv("stats"))
        };
        let mut best = (0, 0);
        for l in 1..count {
            let area = stat(l, imgproc::CC_STAT_AREA)?;
            if area > best.1 {
                best = (l, area);
            }
        }
        let (w, h) = (closed.cols(), closed.rows());
        let (l, n) = best;
        if n < 100 {
            return Err(bad(format!(
                "only {n} object pixels on black; a snapshot shows the part alone on black"
            )));
        }
        let (u0, v0) = (
            stat(l, imgproc::CC_STAT_LEFT)?,
            stat(l, imgproc::CC_STAT_TOP)?,
        );
        let u1 = u0 + stat(l, imgproc::CC_STAT_WIDTH)? - 1;
        let v1 = v0 + stat(l, imgproc::CC_STAT_HEIGHT)? - 1;
        let mut part = Mat::default();
        core::compare(&labels, &Scalar::all(f64::from(l)), &mut part, core::CMP_EQ)
            .map_err(cv("mask"))?;
        // the long axis: the snapshot's axis file, or the outline's second
        // moments (the principal axis)
        let mo = imgproc::moments(&part, true).map_err(cv("moments"))?;
        let axis = match axis_deg {
            Some(a) => {
                let (s, c) = a.to_radians().sin_cos();
                [c, -s]
            }
            None => {
                let phi = 0.5 * (2.0 * mo.mu11).atan2(mo.mu20 - mo.mu02);
                [phi.cos(), phi.sin()]
            }
        };
        let (cx, cy) = (mo.m10 / mo.m00, mo.m01 / mo.m00);
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        // how far the part reaches from the snapshot's centre, along its
        // axis and across it
        let sc = [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
        let mut reach = [0.0f64; 2];
        {
            let pd = part.data_bytes().map_err(cv("mask"))?;
            for v in v0..=v1 {
                for u in u0..=u1 {
                    if pd[(v * w + u) as usize] != 0 {
                        let t = (f64::from(u) - cx) * axis[0] + (f64::from(v) - cy) * axis[1];
                        lo = lo.min(t);
                        hi = hi.max(t);
                        let (du, dv) = (f64::from(u) - sc[0], f64::from(v) - sc[1]);
                        reach[0] = reach[0].max((du * axis[0] + dv * axis[1]).abs());
                        reach[1] = reach[1].max((dv * axis[0] - du * axis[1]).abs());
                    }
                }
            }
        }
        let e = 2 * opts.erode_px.max(0) + 1;
        let ke = imgproc::get_structuring_element_def(imgproc::MORPH_RECT, Size::new(e, e))
            .map_err(cv("structuring element"))?;
        let mut mask = Mat::default();
        imgproc::erode(
            &part,
            &mut mask,
            &ke,
            Point::new(-1, -1),
            1,
            core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .map_err(cv("erode"))?;
        let mut grey = Mat::default();
        g8.convert_to(&mut grey, core::CV_32F, 1.0, 0.0)
            .map_err(cv("convert"))?;
        // only the object and a margin: ECC takes the gradients of all of it
        let m = 4;
        let (cu0, cv0) = ((u0 - m).max(0), (v0 - m).max(0));
        let roi = core::Rect::new(
            cu0,
            cv0,
            (u1 + m + 1).min(w) - cu0,
            (v1 + m + 1).min(h) - cv0,
        );
        let crop = |img: &Mat| -> Result<Mat, VisionError> {
            Mat::roi(img, roi)
                .map_err(cv("crop"))?
                .try_clone()
                .map_err(cv("crop"))
        };
        let mask = crop(&mask)?;
        let ends = end_halves(&mask, [cx - f64::from(cu0), cy - f64::from(cv0)], axis)?;
        let cells = grid_cells(
            &mask,
            [cx - f64::from(cu0), cy - f64::from(cv0)],
            axis,
            [lo, hi],
        )?;
        let grey = crop(&grey)?;
        // the snapshot softened as a patch resized to half is, for
        // `PoseRefiner::search`
        let mut soft = Mat::default();
        imgproc::gaussian_blur_def(&grey, &mut soft, core::Size::new(0, 0), 0.8)
            .map_err(cv("soften snapshot"))?;
        Ok(Template {
            grey,
            soft,
            mask,
            ends,
            cells,
            centre: [
                (w as f64 - 1.0) / 2.0 - f64::from(cu0),
                (h as f64 - 1.0) / 2.0 - f64::from(cv0),
            ],
            half_len_px: (hi - lo + 1.0) / 2.0,
            reach_px: [reach[0] + 0.5, reach[1] + 0.5],
            axis,
            symmetry_deg,
        })
    }
}

impl PoseRefiner {
    /// A refiner for the classes given (name, symmetry in degrees), in the
    /// order the detections number them; each needs `<dir>/<name>.png`.
    pub fn load(
        camera: CameraCalibration,
        dir: &Path,
        classes: &[(String, f64)],
        opts: RefineOptions,
    ) -> Result<PoseRefiner, VisionError> {
        if opts.iterations < 1 {
            return Err(VisionError::Setting {
                key: "refine".into(),
                reason: format!("{} iterations: need at least 1", opts.iterations),
            });
        }
        let mut templates = Vec::new();
        for (name, symmetry) in classes {
            let path: PathBuf = dir.join(format!("{name}.png"));
            let img = read_bgr(&path).map_err(|e| VisionError::Model {
                name: name.clone(),
                path: path.clone(),
                reason: format!(
                    "{e} (the refinement needs a snapshot per class; setting `localizer.sift_models`)"
                ),
            })?;
            let axis = crate::vision::sift::read_snapshot_axis(&path)?;
            templates.push(Template::from_image(
                name, &img, &path, *symmetry, axis, &opts,
            )?);
        }
        Ok(PoseRefiner {
            camera,
            templates,
            opts,
        })
    }

    /// The refiner a cell config describes: the camera calibration of
    /// `camera.calibration`, the snapshots of `localizer.sift_models`.
    pub fn from_config(
        cfg: &crate::config::CellConfig,
        classes: &[(String, f64)],
    ) -> Result<PoseRefiner, VisionError> {
        let camera = CameraCalibration::load(&cfg.camera.calibration)?;
        PoseRefiner::for_camera(cfg, camera, classes)
    }

    /// As [`Self::from_config`], undistorting with `camera`.
    pub fn for_camera(
        cfg: &crate::config::CellConfig,
        camera: CameraCalibration,
        classes: &[(String, f64)],
    ) -> Result<PoseRefiner, VisionError> {
        let opts = RefineOptions {
            erode_px: cfg.localizer.refine_erode_px as i32,
            reject_below: cfg.localizer.refine_reject_below,
            from_end: cfg.localizer.refine_from_end,
            max_shift_px: cfg.localizer.refine_max_shift_px.unwrap_or(MAX_SHIFT_PX),
            max_turn_deg: cfg.localizer.refine_max_turn_deg.unwrap_or(MAX_TURN_DEG),
            ..RefineOptions::default()
        };
        PoseRefiner::load(camera, &cfg.localizer.sift_models, classes, opts)
    }

    /// Check a frame against the calibration and make it grey.
    pub fn prepare<'a>(&self, frame: &'a Mat) -> Result<GreyFrame<'a>, VisionError> {
        let (w, h) = (frame.cols(), frame.rows());
        if w != self.camera.width_px as i32 || h != self.camera.height_px as i32 {
            return Err(VisionError::BadFrame {
                reason: format!(
                    "frame is {w}x{h} px but the camera calibration is for {}x{} px; \
                     the refinement needs the camera's own frames (setting `localizer.unet_refine`)",
                    self.camera.width_px, self.camera.height_px
                ),
            });
        }
        let n = frame.channels();
        if n != 1 && n != 3 {
            return Err(VisionError::BadFrame {
                reason: format!("{n} channels; expected BGR or grey"),
            });
        }
        Ok(GreyFrame(frame))
    }

    /// Refine one detection of class index `class` (coarse centre in frame px,
    /// angle in degrees).
    pub fn refine(
        &self,
        frame: &GreyFrame<'_>,
        class: usize,
        center_px: [f64; 2],
        angle_deg: f64,
    ) -> Result<Outcome, VisionError> {
        let Some(t) = self.templates.get(class) else {
            return Ok(Outcome::Kept(Kept::UnknownClass));
        };
        if !(center_px[0].is_finite() && center_px[1].is_finite() && angle_deg.is_finite()) {
            return Ok(Outcome::Kept(Kept::NoConvergence));
        }
        let (cu, theta_u) = self.undistort_pose(center_px, angle_deg);
        // the patch: undistorted pixels around the coarse centre, on the
        // frame's own grid (a grid turned to the part would blur it: the
        // refined angles came out 10 - 20 % worse), as big as the
        // part turned to the coarse angle, and a margin for the farthest
        // move a refinement may make
        let reach = self.opts.max_shift_px
            + t.half_len_px * self.opts.max_turn_deg.clamp(0.0, 90.0).to_radians().sin();
        let (hx, hy) = patch_half(t, theta_u, reach);
        let origin = [cu[0].round() - f64::from(hx), cu[1].round() - f64::from(hy)];
        let patch = self.patch(frame, origin, 2 * hx + 1, 2 * hy + 1)?;
        let pc = [cu[0] - origin[0], cu[1] - origin[1]];
        let criteria = self.criteria(self.opts.iterations)?;
        // each start's warp, and how well the snapshot matches there
        let mut tries = Vec::with_capacity(2);
        for flip in flips(t) {
            let init = start_warp(t, theta_u + flip, pc);
            let at_start = if flips(t).len() > 1 {
                // NaN (no overlap) ranks last
                let c = start_correlations(&t.grey, &patch, &warp_mat(&init)?, &[&t.mask])?[0];
                if c.is_nan() { f64::NEG_INFINITY } else { c }
            } else {
                0.0
            };
            tries.push((at_start, init));
        }
        // the alignment from the start that matches best; from the other as
        // well only when the two are close, or the first does not converge:
        // the print of a part that looks alike either way round gives the
        // same answer from both, one that does not tells them apart at once
        // (docs/unet.md, "Refinement": one alignment a part instead of two)
        tries.sort_by(|a, b| b.0.total_cmp(&a.0));
        let close =
            tries.len() > 1 && (tries[0].0 - tries[1].0 < FLIP_MARGIN || !tries[0].0.is_finite());
        let mut best: Option<(f64, Warp)> = None;
        for (k, (_, init)) in tries.iter().enumerate() {
            if k > 0 && best.is_some() && !close {
                break;
            }
            best = better(best, align(t, &patch, init, &t.mask, criteria)?);
        }
        let inits: Vec<&Warp> = tries.iter().map(|(_, w)| w).collect();
        let (best, from_end) = self.or_an_end(t, &patch, &inits, best, criteria)?;
        let Some((cc, m)) = best else {
            // nothing aligned from any start, whole or an end: with a
            // rejection bound that is no part either (on the photographed
            // validation tables such detections were false ones)
            if self.opts.reject_below > 0.0 {
                return Ok(Outcome::Rejected {
                    correlation: f64::NAN,
                });
            }
            return Ok(Outcome::Kept(Kept::NoConvergence));
        };
        if cc < self.opts.reject_below {
            return Ok(Outcome::Rejected { correlation: cc });
        }
        if cc < self.opts.min_correlation {
            return Ok(Outcome::Kept(Kept::LowCorrelation(cc)));
        }
        let Some((cf, angle)) = self.pose_of(t, &m, origin) else {
            return Ok(Outcome::Kept(Kept::NoConvergence));
        };
        let shift_px = (cf[0] - center_px[0]).hypot(cf[1] - center_px[1]);
        let turn_deg = angle_diff_deg(angle, angle_deg, t.symmetry_deg);
        if !(shift_px <= self.opts.max_shift_px && turn_deg <= self.opts.max_turn_deg) {
            return Ok(Outcome::Kept(Kept::Moved { shift_px, turn_deg }));
        }
        Ok(Outcome::Refined {
            center_px: cf,
            angle_deg: angle,
            correlation: cc,
            from_end,
        })
    }

    /// Look for a part of class `class` where the network painted only one
    /// of its circles (the other end hidden, or too faint to pair): each
    /// hypothesis is a pose it could have (frame px, deg). The snapshot is
    /// matched at every hypothesis before any alignment, aligned from the
    /// [`SEARCH_STARTS`] that match best, each by the mask it matched best
    /// with (the whole, or an end with `from_end`; the best start by the
    /// others too when that fails), and the first alignment gives the part when it reaches
    /// `min_correlation` and lies within `max_shift_px` and `max_turn_deg`
    /// of the hypothesis it started from. `None`: no part there.
    pub fn search(
        &self,
        frame: &GreyFrame<'_>,
        class: usize,
        hypotheses: &[([f64; 2], f64)],
        max_shift_px: f64,
        max_turn_deg: f64,
    ) -> Result<Option<Found>, VisionError> {
        let Some(t) = self.templates.get(class) else {
            return Ok(None);
        };
        let poses: Vec<([f64; 2], f64, [f64; 2], f64)> = hypotheses
            .iter()
            .filter(|(c, a)| c[0].is_finite() && c[1].is_finite() && a.is_finite())
            .map(|&(c, a)| {
                let (cu, tu) = self.undistort_pose(c, a);
                (c, a, cu, tu)
            })
            .collect();
        if poses.is_empty() {
            return Ok(None);
        }
        // a patch per hypothesis, as in `refine`, for the farthest move
        let reach = max_shift_px + t.half_len_px * max_turn_deg.clamp(0.0, 90.0).to_radians().sin();
        let criteria = self.criteria(SEARCH_ITERATIONS.min(self.opts.iterations))?;
        // each hypothesis's patch is a window of one patch around them all
        // (undistorting a patch costs more than all its matching)
        let boxes: Vec<([f64; 2], i32, i32)> = poses
            .iter()
            .map(|(_, _, cu, tu)| {
                let (hx, hy) = patch_half(t, *tu, reach);
                let origin = [cu[0].round() - f64::from(hx), cu[1].round() - f64::from(hy)];
                (origin, 2 * hx + 1, 2 * hy + 1)
            })
            .collect();
        let (lo, hi) = boxes
            .iter()
            .fold(([f64::MAX; 2], [f64::MIN; 2]), |(lo, hi), (o, w, h)| {
                (
                    [lo[0].min(o[0]), lo[1].min(o[1])],
                    [
                        hi[0].max(o[0] + f64::from(*w)),
                        hi[1].max(o[1] + f64::from(*h)),
                    ],
                )
            });
        let (span_w, span_h) = (hi[0] - lo[0], hi[1] - lo[1]);
        let apart: f64 = boxes
            .iter()
            .map(|(_, w, h)| f64::from(*w) * f64::from(*h))
            .sum();
        // hypotheses spread wide apart: a patch each
        let whole = if span_w * span_h <= apart && span_w.max(span_h) <= 4096.0 {
            Some(self.patch(frame, lo, span_w as i32, span_h as i32)?)
        } else {
            None
        };
        // the whole, or with `from_end` an end too: a part with one end
        // hidden matches poorly as a whole, and is aligned by the end that
        // matches best at the outset
        let soft = &t.soft;
        let mut masks = vec![&t.mask];
        if self.opts.from_end {
            masks.extend(t.ends.iter());
        }
        let mut patches = Vec::with_capacity(poses.len());
        let mut tries = Vec::new();
        for (k, ((_, _, cu, tu), (origin, pw, ph))) in poses.iter().zip(&boxes).enumerate() {
            let origin = *origin;
            let patch = match &whole {
                Some(all) => {
                    let at = core::Rect::new(
                        (origin[0] - lo[0]) as i32,
                        (origin[1] - lo[1]) as i32,
                        *pw,
                        *ph,
                    );
                    Mat::roi(all, at)
                        .map_err(cv("window"))?
                        .try_clone()
                        .map_err(cv("window"))?
                }
                None => self.patch(frame, origin, *pw, *ph)?,
            };
            let pc = [cu[0] - origin[0], cu[1] - origin[1]];
            // matched and aligned at half size: a quarter of the work, and
            // the refinement polishes the pose it gives at full size
            let mut small = Mat::default();
            imgproc::resize(
                &patch,
                &mut small,
                core::Size::new((*pw + 1) / 2, (*ph + 1) / 2),
                0.0,
                0.0,
                imgproc::INTER_AREA,
            )
            .map_err(cv("half patch"))?;
            let scale = [
                f64::from(*pw) / f64::from(small.cols().max(1)),
                f64::from(*ph) / f64::from(small.rows().max(1)),
            ];
            for flip in flips(t) {
                let init = to_half(&start_warp(t, tu + flip, pc), scale);
                let cs = start_correlations(soft, &small, &warp_mat(&init)?, &masks)?;
                // the mask that matches best (NaN last)
                let Some((m, c)) = cs
                    .into_iter()
                    .enumerate()
                    .filter(|(_, c)| !c.is_nan())
                    .max_by(|a, b| a.1.total_cmp(&b.1))
                else {
                    continue;
                };
                // a start the snapshot matches this poorly is no part's
                // (the tuning sets' parts found all started above it)
                if c >= SEARCH_MIN_START {
                    tries.push((c, k, init, m));
                }
            }
            patches.push((origin, small, scale));
        }
        tries.sort_by(|a, b| b.0.total_cmp(&a.0));
        tries.truncate(SEARCH_STARTS);
        let mut found: Option<Found> = None;
        // the best alignment that fell short: by the cells that match there
        let mut short: Option<(f64, usize, Warp)> = None;
        for (rank, (_, k, init, mask)) in tries.iter().enumerate() {
            let patch = &patches[*k].1;
            let mut best =
                align_grey(soft, patch, init, masks[*mask], criteria)?.map(|b| (b, *mask));
            // from the best start, the other masks too when that one fails
            if rank == 0 && !best.is_some_and(|((cc, _), _)| cc >= self.opts.min_correlation) {
                for (i, other) in masks.iter().enumerate().filter(|(i, _)| i != mask) {
                    if let Some(b) = align_grey(soft, patch, init, other, criteria)?
                        && best.as_ref().is_none_or(|((cc, _), _)| b.0 > *cc)
                    {
                        best = Some((b, i));
                    }
                }
            }
            let Some(((cc, m), used)) = best else {
                continue;
            };
            let from_end = used > 0;
            if cc < self.opts.min_correlation {
                if short.is_none_or(|(sc, _, _)| cc > sc) {
                    short = Some((cc, *k, m));
                }
                continue;
            }
            found = self.found_near(
                t,
                &m,
                &patches[*k],
                poses[*k],
                cc,
                from_end,
                max_shift_px,
                max_turn_deg,
            );
            if found.is_some() {
                break;
            }
        }
        if found.is_none()
            && let Some((_, k, m)) = short
            && let Some((cc, mc)) = visible_cells(t, soft, &patches[k].1, &m, criteria)?
            && cc >= self.opts.min_correlation
        {
            found = self.found_near(
                t,
                &mc,
                &patches[k],
                poses[k],
                cc,
                true,
                max_shift_px,
                max_turn_deg,
            );
        }
        Ok(found)
    }

    /// The part a half-size alignment `m` on `patch` (its origin, the
    /// patch, its scale) gives, if it lies within `max_shift_px` and
    /// `max_turn_deg` of the hypothesis `pose` it started from.
    #[allow(clippy::too_many_arguments)]
    fn found_near(
        &self,
        t: &Template,
        m: &Warp,
        patch: &([f64; 2], Mat, [f64; 2]),
        pose: ([f64; 2], f64, [f64; 2], f64),
        correlation: f64,
        from_end: bool,
        max_shift_px: f64,
        max_turn_deg: f64,
    ) -> Option<Found> {
        let (origin, _, scale) = patch;
        let (c, a, _, _) = pose;
        let (cf, angle) = self.pose_of(t, &from_half(m, *scale), *origin)?;
        // the first start that matches well and stays near its
        // hypothesis gives the part
        ((cf[0] - c[0]).hypot(cf[1] - c[1]) <= max_shift_px
            && angle_diff_deg(angle, a, t.symmetry_deg) <= max_turn_deg)
            .then_some(Found {
                center_px: cf,
                angle_deg: angle,
                correlation,
                from_end,
            })
    }

    /// Whether the point `p` (frame px) lies on a part of class `class`
    /// at this pose (frame px, deg), or within 2 px of its outline: the
    /// snapshot's length and width about its axis.
    pub fn covers(&self, class: usize, center_px: [f64; 2], angle_deg: f64, p: [f64; 2]) -> bool {
        let Some(t) = self.templates.get(class) else {
            return false;
        };
        let (s, c) = angle_deg.to_radians().sin_cos();
        let (du, dv) = (p[0] - center_px[0], p[1] - center_px[1]);
        let along = du * c - dv * s;
        let across = du * s + dv * c;
        along.abs() <= t.reach_px[0] + COVER_MARGIN_PX
            && across.abs() <= t.reach_px[1] + COVER_MARGIN_PX
    }

    /// How far a part of class `class` reaches from its centre along its
    /// axis and across it (snapshot px, about frame px at the table).
    pub fn reach_px(&self, class: usize) -> Option<[f64; 2]> {
        self.templates.get(class).map(|t| t.reach_px)
    }

    /// The farthest a refinement may move the network's centre (px).
    pub fn max_shift_px(&self) -> f64 {
        self.opts.max_shift_px
    }

    /// ... and turn its angle (deg).
    pub fn max_turn_deg(&self) -> f64 {
        self.opts.max_turn_deg
    }

    /// A pose in frame px and degrees as undistorted px and the angle there.
    fn undistort_pose(&self, center_px: [f64; 2], angle_deg: f64) -> ([f64; 2], f64) {
        let cam = &self.camera;
        let cu = cam.undistort_px(center_px);
        let (s, c) = angle_deg.to_radians().sin_cos();
        let q = cam.undistort_px([center_px[0] + 10.0 * c, center_px[1] - 10.0 * s]);
        (cu, angle_of_px(q[0] - cu[0], q[1] - cu[1]))
    }

    /// The ECC's stopping rule.
    fn criteria(&self, iterations: i32) -> Result<TermCriteria, VisionError> {
        TermCriteria::new(
            core::TermCriteria_COUNT + core::TermCriteria_EPS,
            iterations,
            self.opts.eps,
        )
        .map_err(cv("criteria"))
    }

    /// A `pw` x `ph` patch of undistorted pixels whose top left is the
    /// undistorted point `origin`, resampled from the frame.
    fn patch(
        &self,
        frame: &GreyFrame<'_>,
        origin: [f64; 2],
        pw: i32,
        ph: i32,
    ) -> Result<Mat, VisionError> {
        let cam = &self.camera;
        let mut map_x = Mat::new_rows_cols_with_default(ph, pw, core::CV_32F, Scalar::all(0.0))
            .map_err(cv("map"))?;
        let mut map_y = map_x.try_clone().map_err(cv("map"))?;
        {
            let mx = map_x.data_typed_mut::<f32>().map_err(cv("map"))?;
            let my = map_y.data_typed_mut::<f32>().map_err(cv("map"))?;
            for r in 0..ph {
                for c in 0..pw {
                    let d = cam.distort_px([f64::from(c) + origin[0], f64::from(r) + origin[1]]);
                    let i = (r * pw + c) as usize;
                    mx[i] = d[0] as f32;
                    my[i] = d[1] as f32;
                }
            }
        }
        let source = frame.region(&mut map_x, &mut map_y)?;
        let mut patch = Mat::default();
        imgproc::remap(
            &source,
            &mut patch,
            &map_x,
            &map_y,
            imgproc::INTER_LINEAR,
            core::BORDER_REPLICATE,
            Scalar::all(0.0),
        )
        .map_err(cv("remap"))?;
        Ok(patch)
    }

    /// A part partly under something matches at one end only (or not at
    /// all as a whole): with `from_end`, when the whole's `best` is below
    /// `min_correlation`, each end half is aligned alone from each start,
    /// and the better end replaces it when it matches as well as a whole
    /// part must. Returns the alignment and whether it is an end's.
    fn or_an_end(
        &self,
        t: &Template,
        patch: &Mat,
        inits: &[&Warp],
        best: Option<(f64, Warp)>,
        criteria: TermCriteria,
    ) -> Result<(Option<(f64, Warp)>, bool), VisionError> {
        if !self.opts.from_end || best.is_some_and(|(cc, _)| cc >= self.opts.min_correlation) {
            return Ok((best, false));
        }
        let mut ends = None;
        for init in inits {
            for end in &t.ends {
                ends = better(ends, align(t, patch, init, end, criteria)?);
            }
        }
        match ends {
            Some((ce, me)) if ce >= self.opts.min_correlation => Ok((Some((ce, me)), true)),
            _ => {
                // the cells that match where the best alignment put the part
                let from = better(best, ends);
                if let Some((_, m)) = &from
                    && let Some((cc, mc)) = visible_cells(t, &t.grey, patch, m, criteria)?
                    && cc >= self.opts.min_correlation
                {
                    return Ok((Some((cc, mc)), true));
                }
                Ok((best, false))
            }
        }
    }

    /// The pose (frame px, deg) a warp (patch -> snapshot, the patch's top
    /// left at the undistorted point `origin`) gives the snapshot's part:
    /// its centre, and the angle of the chord to its canonical end. `None`
    /// for a degenerate warp.
    fn pose_of(&self, t: &Template, m: &Warp, origin: [f64; 2]) -> Option<([f64; 2], f64)> {
        let cam = &self.camera;
        // snapshot -> patch: the inverse of the affine warp
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        if !det.is_finite() || det.abs() < 1e-6 {
            return None;
        }
        let to_frame = |ps: [f64; 2]| {
            let (dx, dy) = (ps[0] - m[0][2], ps[1] - m[1][2]);
            let xp = (m[1][1] * dx - m[0][1] * dy) / det;
            let yp = (-m[1][0] * dx + m[0][0] * dy) / det;
            cam.distort_px([xp + origin[0], yp + origin[1]])
        };
        let cf = to_frame(t.centre);
        let (ax, hl) = (t.axis, t.half_len_px);
        let e1 = to_frame([t.centre[0] + hl * ax[0], t.centre[1] + hl * ax[1]]);
        let e2 = to_frame([t.centre[0] - hl * ax[0], t.centre[1] - hl * ax[1]]);
        let end = canonical_end(t.symmetry_deg, e1, e2);
        Some((cf, angle_of_px(end[0] - cf[0], end[1] - cf[1])))
    }
}

/// Half the width and height (px) of a patch that holds the part turned
/// to `theta_u` (deg) and moved up to `reach` px at its ends, with a
/// margin.
fn patch_half(t: &Template, theta_u: f64, reach: f64) -> (i32, i32) {
    let m = reach.ceil().clamp(0.0, 64.0) + f64::from(PATCH_MARGIN_PX);
    let (sb, cb) = theta_u.to_radians().sin_cos();
    let (sb, cb) = (sb.abs(), cb.abs());
    let [a, b] = t.reach_px;
    let half = |e: f64| (e + m).ceil() as i32;
    (half(cb * a + sb * b), half(sb * a + cb * b))
}

/// The turns a start is tried at: a part that looks the same after a half
/// turn may lie either way round.
fn flips(t: &Template) -> &'static [f64] {
    if t.symmetry_deg <= 180.0 + 1e-9 {
        &[0.0, 180.0]
    } else {
        &[0.0]
    }
}

/// The start warp (patch -> snapshot) that lays a part at `theta_u` (deg,
/// undistorted) and `pc` (patch px) on the snapshot's: the axis onto the
/// snapshot's, centre onto centre.
fn start_warp(t: &Template, theta_u: f64, pc: [f64; 2]) -> Warp {
    let phi = t.axis[1].atan2(t.axis[0]).to_degrees();
    let (sn, cs) = (theta_u + phi).to_radians().sin_cos();
    let r = [[cs, -sn], [sn, cs]];
    [
        [
            r[0][0],
            r[0][1],
            t.centre[0] - (r[0][0] * pc[0] + r[0][1] * pc[1]),
        ],
        [
            r[1][0],
            r[1][1],
            t.centre[1] - (r[1][0] * pc[0] + r[1][1] * pc[1]),
        ],
    ]
}

/// A warp of full-size patch pixels as one of a patch resized by 1 /
/// `scale` (pixel-area geometry: full = scale * half + (scale - 1) / 2).
fn to_half(w: &Warp, scale: [f64; 2]) -> Warp {
    let o = [0.5 * (scale[0] - 1.0), 0.5 * (scale[1] - 1.0)];
    let row = |r: [f64; 3]| {
        [
            r[0] * scale[0],
            r[1] * scale[1],
            r[2] + r[0] * o[0] + r[1] * o[1],
        ]
    };
    [row(w[0]), row(w[1])]
}

/// [`to_half`] undone.
fn from_half(w: &Warp, scale: [f64; 2]) -> Warp {
    let o = [0.5 * (scale[0] - 1.0), 0.5 * (scale[1] - 1.0)];
    let row = |r: [f64; 3]| {
        let (a, b) = (r[0] / scale[0], r[1] / scale[1]);
        [a, b, r[2] - a * o[0] - b * o[1]]
    };
    [row(w[0]), row(w[1])]
}

impl GreyFrame<'_> {
    /// The part of the frame that the maps read (and a pixel more for the
    /// interpolation), grey and `CV_32F`, with the maps moved to it: the
    /// patch comes out as it would from the whole frame made grey.
    fn region(&self, map_x: &mut Mat, map_y: &mut Mat) -> Result<Mat, VisionError> {
        let (w, h) = (self.0.cols(), self.0.rows());
        let mut lo = [f32::MAX; 2];
        let mut hi = [f32::MIN; 2];
        for (k, m) in [&*map_x, &*map_y].into_iter().enumerate() {
            for &v in m.data_typed::<f32>().map_err(cv("map"))? {
                lo[k] = lo[k].min(v);
                hi[k] = hi[k].max(v);
            }
        }
        // non-finite maps give an empty span: a pixel of the frame's edge
        let span = |lo: f32, hi: f32, n: i32| {
            let a = if lo.is_finite() {
                (lo.floor() as i64 - 1).clamp(0, i64::from(n) - 1)
            } else {
                0
            } as i32;
            let b = if hi.is_finite() {
                (hi.ceil() as i64 + 2).clamp(i64::from(a) + 1, i64::from(n))
            } else {
                i64::from(a) + 1
            } as i32;
            (a, b)
        };
        let (u0, u1) = span(lo[0], hi[0], w);
        let (v0, v1) = span(lo[1], hi[1], h);
        let part = Mat::roi(self.0, core::Rect::new(u0, v0, u1 - u0, v1 - v0))
            .map_err(cv("region"))?
            .try_clone()
            .map_err(cv("region"))?;
        let g8 = grey(&part)?;
        let mut g = Mat::default();
        g8.convert_to(&mut g, core::CV_32F, 1.0, 0.0)
            .map_err(cv("convert"))?;
        for (m, o) in [(map_x, u0), (map_y, v0)] {
            for v in m.data_typed_mut::<f32>().map_err(cv("map"))? {
                *v -= o as f32;
            }
        }
        Ok(g)
    }
}

/// `mask` cut across `axis` at `centre` (px of the mask): the pixels on the
/// `+axis` side (and on the line), and the others.
fn end_halves(mask: &Mat, centre: [f64; 2], axis: [f64; 2]) -> Result<[Mat; 2], VisionError> {
    let w = mask.cols();
    let mut ends = [
        mask.try_clone().map_err(cv("mask"))?,
        mask.try_clone().map_err(cv("mask"))?,
    ];
    let [plus, minus] = &mut ends;
    let (pd, md) = (
        plus.data_bytes_mut().map_err(cv("mask"))?,
        minus.data_bytes_mut().map_err(cv("mask"))?,
    );
    for (i, (p, m)) in pd.iter_mut().zip(md.iter_mut()).enumerate() {
        let (u, v) = ((i as i32 % w) as f64, (i as i32 / w) as f64);
        if (u - centre[0]) * axis[0] + (v - centre[1]) * axis[1] >= 0.0 {
            *m = 0;
        } else {
            *p = 0;
        }
    }
    Ok(ends)
}

/// `mask` cut into [`CELLS_ALONG`] cells along `axis` (between `span`, the
/// part's extent along it from `centre`) and two across it, each with its
/// pixel count (empty cells left out).
fn grid_cells(
    mask: &Mat,
    centre: [f64; 2],
    axis: [f64; 2],
    span: [f64; 2],
) -> Result<Vec<(Mat, i32)>, VisionError> {
    let n = CELLS_ALONG;
    let w = mask.cols();
    let step = ((span[1] - span[0]) / n as f64).max(1e-6);
    // each pixel's cell, once
    let of: Vec<usize> = (0..mask.total() as i32)
        .map(|i| {
            let (du, dv) = ((i % w) as f64 - centre[0], (i / w) as f64 - centre[1]);
            let along = du * axis[0] + dv * axis[1];
            let across = dv * axis[0] - du * axis[1];
            let a = (((along - span[0]) / step).floor().max(0.0) as usize).min(n - 1);
            2 * a + usize::from(across >= 0.0)
        })
        .collect();
    let mut cells = Vec::with_capacity(2 * n);
    for k in 0..2 * n {
        let mut c = mask.try_clone().map_err(cv("mask"))?;
        let mut px = 0;
        for (p, &cell) in c.data_bytes_mut().map_err(cv("mask"))?.iter_mut().zip(&of) {
            if cell != k {
                *p = 0;
            } else if *p != 0 {
                px += 1;
            }
        }
        if px > 0 {
            cells.push((c, px));
        }
    }
    Ok(cells)
}

/// Align `grey` (a snapshot, or its softened copy for a half-size patch)
/// on `patch` again from `m` by the cells of `t` that match there: those
/// whose correlation at `m` reaches [`CELL_MIN_CORRELATION`], if they hold
/// at least half of the part's pixels. `None` when too few match or the
/// alignment fails.
fn visible_cells(
    t: &Template,
    grey: &Mat,
    patch: &Mat,
    m: &Warp,
    criteria: TermCriteria,
) -> Result<Option<(f64, Warp)>, VisionError> {
    let size = grey.size().map_err(cv("snapshot"))?;
    let w = warp_mat(m)?;
    let into_snapshot = |src: &Mat, interp: i32| -> Result<Mat, VisionError> {
        let mut dst = Mat::default();
        imgproc::warp_affine(
            src,
            &mut dst,
            &w,
            size,
            interp,
            core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .map_err(cv("warp patch"))?;
        Ok(dst)
    };
    let seen = into_snapshot(patch, imgproc::INTER_LINEAR)?;
    let ones = Mat::new_size_with_default(
        patch.size().map_err(cv("patch"))?,
        core::CV_8U,
        Scalar::all(255.0),
    )
    .map_err(cv("patch"))?;
    let inside = into_snapshot(&ones, imgproc::INTER_NEAREST)?;
    let mut union =
        Mat::new_size_with_default(size, core::CV_8U, Scalar::all(0.0)).map_err(cv("mask"))?;
    let mut px = 0;
    for (cell, n) in &t.cells {
        let mut m = Mat::default();
        core::bitwise_and_def(cell, &inside, &mut m).map_err(cv("mask"))?;
        if core::count_non_zero(&m).map_err(cv("mask"))? < 16 {
            continue;
        }
        let c = video::compute_ecc(grey, &seen, &m).unwrap_or(f64::NAN);
        if c >= CELL_MIN_CORRELATION {
            let mut u = Mat::default();
            core::bitwise_or_def(&union, cell, &mut u).map_err(cv("mask"))?;
            union = u;
            px += n;
        }
    }
    // the cells split the mask: their pixels are all of it
    if 2 * px < t.cells.iter().map(|(_, n)| n).sum::<i32>() {
        return Ok(None);
    }
    align_grey(grey, patch, m, &union, criteria)
}

/// An affine warp's 2x3 entries.
type Warp = [[f64; 3]; 2];

/// A 2x3 `CV_32F` warp.
fn warp_mat(m: &Warp) -> Result<Mat, VisionError> {
    let mut w = Mat::new_rows_cols_with_default(2, 3, core::CV_32F, Scalar::all(0.0))
        .map_err(cv("warp"))?;
    let wd = w.data_typed_mut::<f32>().map_err(cv("warp"))?;
    for (i, v) in m.iter().flatten().enumerate() {
        wd[i] = *v as f32;
    }
    Ok(w)
}

/// The snapshot aligned with the patch over `mask` (the whole part's or
/// an end's; affine for an end too: rotation and shift only refined 9
/// parts of the varied tuning set where affine refined 15, at a worse mean
/// angle) from the warp `init` (patch -> snapshot): the correlation and the
/// warp, `None` when it does not converge (not an error: another start or
/// end may).
fn align(
    t: &Template,
    patch: &Mat,
    init: &Warp,
    mask: &Mat,
    criteria: TermCriteria,
) -> Result<Option<(f64, Warp)>, VisionError> {
    align_grey(&t.grey, patch, init, mask, criteria)
}

/// [`align`] with the snapshot's grey given (a softened one for a patch
/// at half size).
fn align_grey(
    grey: &Mat,
    patch: &Mat,
    init: &Warp,
    mask: &Mat,
    criteria: TermCriteria,
) -> Result<Option<(f64, Warp)>, VisionError> {
    let mut w = warp_mat(init)?;
    match video::find_transform_ecc(patch, grey, &mut w, video::MOTION_AFFINE, criteria, mask, 1) {
        Ok(cc) if cc.is_finite() => Ok(Some((cc, warp_of(&w)?))),
        _ => Ok(None),
    }
}

/// The higher-correlation alignment of two.
fn better(a: Option<(f64, Warp)>, b: Option<(f64, Warp)>) -> Option<(f64, Warp)> {
    match (a, b) {
        (Some(x), Some(y)) => Some(if y.0 > x.0 { y } else { x }),
        (x, y) => x.or(y),
    }
}

/// A 2x3 `CV_32F` warp's entries.
fn warp_of(w: &Mat) -> Result<Warp, VisionError> {
    let wd = w.data_typed::<f32>().map_err(cv("warp"))?;
    Ok([
        [f64::from(wd[0]), f64::from(wd[1]), f64::from(wd[2])],
        [f64::from(wd[3]), f64::from(wd[4]), f64::from(wd[5])],
    ])
}

/// The correlations of the snapshot with the patch under `warp` (patch ->
/// snapshot) before any alignment, one over each of `masks` (the whole, an
/// end): the snapshot warped into the patch once, each mask with it. NaN
/// where a mask falls (nearly) outside the patch.
fn start_correlations(
    grey: &Mat,
    patch: &Mat,
    warp: &Mat,
    masks: &[&Mat],
) -> Result<Vec<f64>, VisionError> {
    let size = patch.size().map_err(cv("patch"))?;
    let warped = |src: &Mat, interp: i32| -> Result<Mat, VisionError> {
        let mut dst = Mat::default();
        imgproc::warp_affine(
            src,
            &mut dst,
            warp,
            size,
            interp + imgproc::WARP_INVERSE_MAP,
            core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .map_err(cv("warp snapshot"))?;
        Ok(dst)
    };
    let grey = warped(grey, imgproc::INTER_LINEAR)?;
    masks
        .iter()
        .map(|m| {
            let mask = warped(m, imgproc::INTER_NEAREST)?;
            if core::count_non_zero(&mask).map_err(cv("mask"))? < 16 {
                return Ok(f64::NAN);
            }
            // an empty or flat overlap has no correlation: ranked last, not an error
            Ok(video::compute_ecc(&grey, patch, &mask).unwrap_or(f64::NAN))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Point2f, RotatedRect, Size2f, Vector};

    /// A snapshot of a 70 x 28 px bar turned by `deg` (towards +v), on black,
    /// with a bright speck far from it.
    fn bar(deg: f32) -> Mat {
        let mut m = Mat::new_rows_cols_with_default(240, 320, core::CV_8UC3, Scalar::all(0.0))
            .expect("mat");
        let r = RotatedRect::new(Point2f::new(159.5, 119.5), Size2f::new(70.0, 28.0), deg)
            .expect("rect");
        let mut pts = [Point2f::default(); 4];
        r.points(&mut pts).expect("points");
        let poly: Vector<Point> = pts
            .iter()
            .map(|p| Point::new((p.x * 16.0).round() as i32, (p.y * 16.0).round() as i32))
            .collect();
        imgproc::fill_convex_poly(&mut m, &poly, Scalar::all(200.0), imgproc::LINE_AA, 4)
            .expect("fill");
        imgproc::circle(
            &mut m,
            Point::new(20, 20),
            2,
            Scalar::all(255.0),
            -1,
            imgproc::LINE_8,
            0,
        )
        .expect("speck");
        m
    }

    #[test]
    fn the_snapshot_axis_and_length_come_from_the_part_not_the_noise() {
        let opts = RefineOptions::default();
        for deg in [0.0f32, 2.0, -3.0] {
            let t =
                Template::from_image("bar", &bar(deg), Path::new("bar.png"), 180.0, None, &opts)
                    .expect("template");
            let phi = t.axis[1].atan2(t.axis[0]).to_degrees();
            // the binary outline's moments of a 70 x 28 px bar are good to
            // about 0.2 deg (1.78 for 2 here); assuming +u would be 2 - 3 off
            assert!((phi - f64::from(deg)).abs() < 0.3, "{deg}: axis {phi}");
            // 70 px long (the fill's anti-aliased edge may add a pixel)
            assert!(
                (t.half_len_px - 35.5).abs() < 1.5,
                "{deg}: {}",
                t.half_len_px
            );
            // cropped to the part and a margin: the speck at (20, 20) is gone
            assert!(
                t.grey.cols() < 100 && t.grey.rows() < 60,
                "{:?}",
                t.grey.size()
            );
        }
    }

    #[test]
    fn an_axis_file_overrides_the_outline() {
        // module convention: counter-clockwise on screen, i.e. towards -v
        let t = Template::from_image(
            "bar",
            &bar(0.0),
            Path::new("bar.png"),
            180.0,
            Some(1.5),
            &RefineOptions::default(),
        )
        .expect("template");
        let phi = (-t.axis[1]).atan2(t.axis[0]).to_degrees();
        assert!((phi - 1.5).abs() < 1e-9, "{phi}");
    }

    #[test]
    fn a_snapshot_without_a_part_is_refused() {
        let black = Mat::new_rows_cols_with_default(240, 320, core::CV_8UC3, Scalar::all(0.0))
            .expect("mat");
        let e = Template::from_image(
            "none",
            &black,
            Path::new("none.png"),
            180.0,
            None,
            &RefineOptions::default(),
        );
        match e {
            Err(VisionError::Model { name, reason, .. }) => {
                assert_eq!(name, "none");
                assert!(reason.contains("object pixels"), "{reason}");
            }
            Err(other) => panic!("wrong error {other}"),
            Ok(_) => panic!("a black snapshot was taken"),
        }
    }
}
