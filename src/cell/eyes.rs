//! The cell's [`Eyes`]: a frame source, a localizer and the calibrated
//! pixel -> table map, turned into table-cm sightings. The same code serves
//! the real camera (`pickcell pick`) and the simulated camera looking at the
//! twin (`pickcell dry-run`, `sim::live`), which renders the twin's true
//! table and arm each time it is asked, like a camera would see them.

use nalgebra::Vector3;
use std::time::Instant;

use super::ports::{Eyes, EyesError, Look, MarkerLook, Sighting};
use crate::arm::estimate::{Ray, basis};
use crate::config::{CellConfig, LocalizerKind, MarkerConfig};
use crate::vision::calibration::TableMap;
use crate::vision::marker::{MarkerBlob, MarkerSearch, find_marker, sight_sd_px};
use crate::vision::sift::SiftLocalizer;
use crate::vision::{Detection, Frame, FrameSource, Localizer, VisionError};

/// The localizers the cell can use, with their phase timings.
pub enum CellLocalizer {
    Sift(SiftLocalizer),
    /// any other localizer (timings: all of it counts as descriptors)
    Other(Box<dyn Localizer>),
}

impl CellLocalizer {
    /// Locate, returning the detections and (descriptor, matching) ms.
    pub fn locate_timed(
        &mut self,
        frame: &Frame,
    ) -> Result<(Vec<Detection>, f64, f64), VisionError> {
        match self {
            CellLocalizer::Sift(s) => {
                let d = s.locate(frame)?;
                let t = s.last_timing;
                Ok((d, t.detect_ms, t.match_ms + t.fit_ms))
            }
            CellLocalizer::Other(l) => {
                let t0 = Instant::now();
                let d = l.locate(frame)?;
                Ok((d, t0.elapsed().as_secs_f64() * 1000.0, 0.0))
            }
        }
    }
}

/// Map a detection to the table: its centre is on the object's top face, so
/// the pixel's ray is cut at the class's height; the long axis is mapped by
/// a second point along it.
pub fn sighting_of(cfg: &CellConfig, map: &TableMap, d: &Detection) -> Option<Sighting> {
    let class = cfg.class_index(&d.class)?;
    let z = cfg.classes[class].height_cm;
    let c = map.px_to_table_at(d.center_px, z)?;
    // image angle: CCW on screen from +u, i.e. direction (cos a, -sin a)
    let a = d.angle_deg.to_radians();
    let step = 10.0;
    let tip = [
        d.center_px[0] + step * a.cos(),
        d.center_px[1] - step * a.sin(),
    ];
    let t = map.px_to_table_at(tip, z)?;
    let angle = (t[1] - c[1]).atan2(t[0] - c[0]);
    if !(c[0].is_finite() && c[1].is_finite() && angle.is_finite()) {
        return None;
    }
    Some(Sighting {
        class,
        x_cm: c[0],
        y_cm: c[1],
        angle_rad: angle,
        center_px: d.center_px,
        score: d.score,
    })
}

/// Frames, localizer and table map as the cell's eyes.
pub struct VisionEyes<F: FrameSource> {
    pub source: F,
    pub localizer: CellLocalizer,
    pub map: TableMap,
    cfg: CellConfig,
    /// the last frame and its detections, for annotated pictures
    pub last: Option<(Frame, Vec<Detection>)>,
}

impl<F: FrameSource> VisionEyes<F> {
    pub fn new(cfg: &CellConfig, source: F, localizer: CellLocalizer, map: TableMap) -> Self {
        VisionEyes {
            source,
            localizer,
            map,
            cfg: cfg.clone(),
            last: None,
        }
    }
}

impl<F: FrameSource> Eyes for VisionEyes<F> {
    fn look(&mut self) -> Result<Look, EyesError> {
        let t0 = Instant::now();
        let frame = next_frame(&mut self.source)?;
        let capture_ms = t0.elapsed().as_secs_f64() * 1000.0;
        let (dets, descriptors_ms, matching_ms) = self
            .localizer
            .locate_timed(&frame)
            .map_err(EyesError::Localizer)?;
        if crate::record::active() {
            crate::record::json(
                crate::record::Topic::Detections,
                &serde_json::json!({ "frame_id": frame_id(&frame), "detections": &dets }),
            );
        }
        let sightings = dets
            .iter()
            .filter_map(|d| sighting_of(&self.cfg, &self.map, d))
            .collect();
        self.last = Some((frame, dets));
        Ok(Look {
            sightings,
            capture_ms,
            descriptors_ms,
            matching_ms,
        })
    }

    fn find_markers(
        &mut self,
        gripper_cm: [f64; 3],
        finger_cm: Option<[f64; 3]>,
    ) -> Result<MarkerLook, EyesError> {
        let frame = next_frame(&mut self.source)?;
        markers_in(&frame, &self.map, &self.cfg.marker, gripper_cm, finger_cm)
    }

    fn camera_centre_cm(&self) -> Option<[f64; 3]> {
        Some(self.map.camera_centre_cm())
    }
}

/// A camera that only looks at the arm's markers (the closed-loop
/// repeatability test): it locates no parts.
pub struct MarkerCamera<F: FrameSource> {
    pub source: F,
    pub map: TableMap,
    marker: MarkerConfig,
}

impl<F: FrameSource> MarkerCamera<F> {
    pub fn new(cfg: &CellConfig, source: F, map: TableMap) -> Self {
        MarkerCamera {
            source,
            map,
            marker: cfg.marker,
        }
    }
}

impl<F: FrameSource> Eyes for MarkerCamera<F> {
    fn look(&mut self) -> Result<Look, EyesError> {
        Err(EyesError::MarkersOnly)
    }

    fn find_markers(
        &mut self,
        gripper_cm: [f64; 3],
        finger_cm: Option<[f64; 3]>,
    ) -> Result<MarkerLook, EyesError> {
        let frame = next_frame(&mut self.source)?;
        markers_in(&frame, &self.map, &self.marker, gripper_cm, finger_cm)
    }
}

/// The camera's line of sight through pixel `px` (table frame), `sd_px`
/// pixels of uncertainty across it, no range; `None` where the map has no
/// ray through it.
pub fn sight_ray(map: &TableMap, px: [f64; 2], sd_px: f64) -> Option<Ray> {
    let (origin_cm, dir) = map.ray(px)?;
    Some(Ray {
        origin_cm,
        dir,
        sd_rad: sd_px / map.camera.fx.max(1.0),
        range_cm: None,
    })
}

/// The rays through the gripper marker and the finger marker in one frame,
/// each looked for near where the estimate puts it and then in the whole
/// picture. A ball the arm half hides is not measured; a partly hidden one
/// counts for less ([`sight_sd_px`]).
pub fn markers_in(
    frame: &Frame,
    map: &TableMap,
    mk: &MarkerConfig,
    gripper_cm: [f64; 3],
    finger_cm: Option<[f64; 3]>,
) -> Result<MarkerLook, EyesError> {
    let ray = |blob: Option<(MarkerBlob, f64)>, radius_cm: f64| {
        let (b, r_px) = blob?;
        let mut ray = sight_ray(map, b.center_px, sight_sd_px(b.area_px, r_px)?)?;
        if b.is_whole() {
            ray.range_cm = range_from_size(map, ray.origin_cm, ray.dir, radius_cm, b.area_px);
        }
        Some(ray)
    };
    let gripper = ray(
        marker_blob_anywhere(frame, map, mk, gripper_cm)?,
        mk.radius_cm,
    );
    let finger = match (mk.finger, finger_cm) {
        (Some(f), Some(at)) => {
            let ball = MarkerConfig {
                colour: f.colour,
                radius_cm: f.radius_cm,
                ..*mk
            };
            ray(marker_blob_anywhere(frame, map, &ball, at)?, f.radius_cm)
        }
        _ => None,
    };
    Ok(MarkerLook { gripper, finger })
}

/// The scatter of a whole ball's radius as its area gives it (px, sd): a
/// fixed part (the blob's edge pixels) and a share of the radius (the
/// shading at the rim, the highlight). Assumptions, to be measured on a
/// real camera.
pub const SIZE_SD_PX: f64 = 0.2;
pub const SIZE_SD_SHARE: f64 = 0.005;

/// The radius (px) of a disc of the blob's area that a ball of `radius_cm`
/// shows at the table point `p`: the calibrated camera's image of the ball's
/// cross-section across the ray (the lens's distortion and the obliquity
/// off the optical axis included).
fn image_radius_px(
    map: &TableMap,
    p: Vector3<f64>,
    dir: Vector3<f64>,
    radius_cm: f64,
) -> Option<f64> {
    let (u, v) = basis(dir);
    let (u, v) = (u * radius_cm, v * radius_cm);
    let px = |q: Vector3<f64>| map.project([q.x, q.y, q.z]);
    let (u0, u1, v0, v1) = (px(p - u)?, px(p + u)?, px(p - v)?, px(p + v)?);
    // conjugate semi-diameters of the ellipse: its area is pi |du x dv|
    let du = [(u1[0] - u0[0]) / 2.0, (u1[1] - u0[1]) / 2.0];
    let dv = [(v1[0] - v0[0]) / 2.0, (v1[1] - v0[1]) / 2.0];
    Some((du[0] * dv[1] - du[1] * dv[0]).abs().sqrt())
}

/// The distance (cm) along the ray at which a ball of `radius_cm` shows an
/// image of `area_px`, with its sd; `None` when no distance between 3 cm and
/// 3 m gives it.
pub fn range_from_size(
    map: &TableMap,
    origin_cm: [f64; 3],
    dir: [f64; 3],
    radius_cm: f64,
    area_px: usize,
) -> Option<(f64, f64)> {
    let r_seen = (area_px as f64 / std::f64::consts::PI).sqrt();
    let (o, d) = (Vector3::from(origin_cm), Vector3::from(dir).normalize());
    let at = |t: f64| image_radius_px(map, o + d * t, d, radius_cm);
    let (mut lo, mut hi) = (3.0, 300.0);
    if !(at(lo)? >= r_seen && at(hi)? <= r_seen) {
        return None;
    }
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if at(mid)? > r_seen {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let t = 0.5 * (lo + hi);
    let sd_r = SIZE_SD_PX + SIZE_SD_SHARE * r_seen;
    Some((t, t * sd_r / r_seen.max(1.0)))
}

/// The gripper marker in a frame, looked for around where the table point
/// `expect_cm` shows (the ball's centre as dead reckoning puts it), with
/// the radius (px) the ball was expected to show at; `None` when that point
/// is behind the camera or no blob of the ball's colour and at least a
/// third of its expected size is there.
pub fn marker_blob(
    frame: &Frame,
    map: &TableMap,
    mk: &MarkerConfig,
    expect_cm: [f64; 3],
) -> Result<Option<(MarkerBlob, f64)>, EyesError> {
    let Some(near) = map.project(expect_cm) else {
        return Ok(None);
    };
    // the ball's expected size in the picture; a third of it must show
    let r_px = map.camera.fx * mk.radius_cm / map.distance_cm(expect_cm).max(1.0);
    let min_area = (std::f64::consts::PI * r_px * r_px / 3.0).max(4.0) as usize;
    let bytes = frame.bgr_bytes().map_err(EyesError::Camera)?;
    let search = MarkerSearch {
        colour: mk.colour,
        near_px: near,
        search_px: mk.search_px,
        min_area_px: min_area,
    };
    let (w, h) = (frame.width_px() as usize, frame.height_px() as usize);
    Ok(find_marker(&bytes, w, h, &search).map(|b| (b, r_px)))
}

/// [`marker_blob`] within the marker's `search_px` of where `expect_cm`
/// shows and, failing that, in the whole picture: the ball's colour is the
/// only one of its kind in the cell, and a pose that dead reckoning has
/// lost can be many centimetres off.
pub fn marker_blob_anywhere(
    frame: &Frame,
    map: &TableMap,
    mk: &MarkerConfig,
    expect_cm: [f64; 3],
) -> Result<Option<(MarkerBlob, f64)>, EyesError> {
    let whole = f64::from(frame.width_px().max(frame.height_px()));
    for window in [mk.search_px, whole] {
        let m = MarkerConfig {
            search_px: window,
            ..*mk
        };
        if let Some(b) = marker_blob(frame, map, &m, expect_cm)? {
            return Ok(Some(b));
        }
    }
    Ok(None)
}

/// The next frame, or why there is none.
pub fn next_frame<F: FrameSource + ?Sized>(source: &mut F) -> Result<Frame, EyesError> {
    match source.next_frame() {
        Ok(Some(f)) => {
            record_frame(&f);
            Ok(f)
        }
        Ok(None) => Err(EyesError::NoFrame),
        Err(e) => Err(EyesError::Camera(e)),
    }
}

/// The recorder's name of a frame: its source and running number.
pub fn frame_id(f: &Frame) -> String {
    format!("{}#{}", f.origin, f.index)
}

/// JPEG quality of recorded frames.
const RECORD_JPEG_QUALITY: i32 = 85;

/// The frame to the flight recorder, as JPEG, if one runs.
fn record_frame(f: &Frame) {
    if !crate::record::active() {
        return;
    }
    use opencv::core::Vector;
    let mut buf = Vector::<u8>::new();
    let params =
        Vector::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, RECORD_JPEG_QUALITY]);
    match opencv::imgcodecs::imencode(".jpg", &f.image, &mut buf, &params) {
        Ok(true) => crate::record::jpeg(&frame_id(f), buf.as_slice()),
        other => {
            tracing::warn!(frame = %frame_id(f), ?other, "recording: the frame could not be encoded")
        }
    }
}

/// Build the localizer the config names; a U-Net's refinement (when
/// `localizer.unet_refine`) undistorts with `camera`, the one the table map uses.
pub fn make_localizer(
    cfg: &CellConfig,
    kind: LocalizerKind,
    camera: &crate::vision::calibration::CameraCalibration,
) -> Result<CellLocalizer, VisionError> {
    match kind {
        LocalizerKind::Sift => {
            let opts = crate::vision::sift::SiftOptions::from_config(cfg);
            let names: Vec<String> = cfg.classes.iter().map(|c| c.name.clone()).collect();
            let models =
                crate::vision::sift::load_database(&cfg.localizer.sift_models, &names, &opts)?;
            Ok(CellLocalizer::Sift(SiftLocalizer::new(models, opts)?))
        }
        LocalizerKind::Unet => make_unet(cfg, camera),
    }
}

fn make_unet(
    cfg: &CellConfig,
    camera: &crate::vision::calibration::CameraCalibration,
) -> Result<CellLocalizer, VisionError> {
    use crate::vision::refine::PoseRefiner;
    use crate::vision::unet::{UnetLocalizer, UnetOptions};
    let mut u = UnetLocalizer::new(&UnetOptions::from_config(&cfg.localizer))?;
    if cfg.localizer.unet_refine {
        let r = PoseRefiner::for_camera(cfg, camera.clone(), &u.refine_classes())?;
        u.set_refiner(Some(r));
    }
    Ok(CellLocalizer::Other(Box::new(u)))
}
