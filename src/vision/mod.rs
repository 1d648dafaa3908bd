//! Vision: what the cell sees and where things are in the picture.
//!
//! This module holds the types every localizer and frame source shares, so
//! that the SIFT localizer, the U-Net localizer, the camera, image files and
//! the simulated camera are interchangeable behind two small traits
//! ([`FrameSource`], [`Localizer`]), chosen once in `main.rs` from config.
//!
//! Conventions (DESIGN.md rule 5):
//! - image frame: pixels, origin at the top-left pixel's centre, `u` to the
//!   right, `v` down; `center_px = [u, v]`.
//! - angles: degrees, the direction of the object's long axis measured
//!   counter-clockwise *as seen on the screen*, i.e. from `+u` towards `-v`:
//!   `angle_deg = atan2(-dv, du)`, wrapped to `(-180, 180]`. A class with a
//!   symmetry of 180 degrees has the same pose at `a` and `a + 180`; compare
//!   angles with [`angle_diff_deg`].
//! - frames are BGR, 8 bits per channel (OpenCV's `CV_8UC3`).

pub mod calibration;
pub mod circles;
pub mod dataset;
pub mod draw;
pub mod eval;
pub mod marker;
pub mod picture;
pub mod refine;
pub mod sift;
pub mod source;
pub mod targets;
pub mod unet;

use std::path::PathBuf;

use opencv::core::{Mat, MatTraitConst, MatTraitConstManual};
use serde::{Deserialize, Serialize};

/// Everything that can go wrong in vision, with the file, device or setting
/// a user needs to fix it.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// An image file could not be read, decoded or written.
    #[error("{path}: {reason}")]
    Image { path: PathBuf, reason: String },
    /// A glob, directory or list named no images.
    #[error("no images found for `{pattern}`")]
    NoImages { pattern: String },
    /// The camera could not be opened or stopped delivering frames.
    #[error("camera `{device}`: {reason}")]
    Camera { device: String, reason: String },
    /// A frame is not what a localizer needs (type, size).
    #[error("bad frame: {reason}")]
    BadFrame { reason: String },
    /// A calibration file is missing, unreadable or inconsistent (`key`
    /// empty: the file as a whole).
    #[error("{}: {}{reason}", .file.display(), key_prefix(.key))]
    Calibration {
        file: PathBuf,
        key: String,
        reason: String,
    },
    /// Calibration could not be computed from the given data.
    #[error("calibration failed: {reason}")]
    CalibrationFailed { reason: String },
    /// A localizer model (SIFT snapshot, ONNX network) is missing or unusable.
    #[error("model `{name}` ({path}): {reason}")]
    Model {
        name: String,
        path: PathBuf,
        reason: String,
    },
    /// A setting (config key or command-line option) has a value that cannot work.
    #[error("setting `{key}`: {reason}")]
    Setting { key: String, reason: String },
    /// A runtime library (e.g. ONNX Runtime) could not be loaded.
    #[error("library {path} (setting `{setting}`): {reason}")]
    Library {
        path: PathBuf,
        setting: String,
        reason: String,
    },
    /// Inference or another computation failed at run time.
    #[error("{what}: {reason}")]
    Compute { what: String, reason: String },
    /// An OpenCV call failed.
    #[error("OpenCV {op}: {reason}")]
    OpenCv { op: String, reason: String },
}

/// `key: ` for an error about one key, nothing for one about the whole file.
fn key_prefix(key: &str) -> String {
    match key.trim() {
        "" | "-" | "." => String::new(),
        k => format!("{k}: "),
    }
}

impl VisionError {
    /// Wrap an OpenCV error, naming the operation.
    pub fn cv(op: &str) -> impl Fn(opencv::Error) -> VisionError + '_ {
        move |e| VisionError::OpenCv {
            op: op.to_string(),
            reason: e.message,
        }
    }
}

/// One picture from a [`FrameSource`]: a BGR `CV_8UC3` image and where it came from.
#[derive(Debug)]
pub struct Frame {
    /// the image, BGR, 8 bits per channel
    pub image: Mat,
    /// running number of this frame from its source (0, 1, ...)
    pub index: u64,
    /// capture time in ms since the source started (virtual time for the simulator)
    pub timestamp_ms: f64,
    /// where it came from (a file name, `camera:0`, `sim`), for reports
    pub origin: String,
}

impl Frame {
    /// Wrap a BGR `CV_8UC3` image; any other type is a [`VisionError::BadFrame`].
    pub fn new(
        image: Mat,
        index: u64,
        timestamp_ms: f64,
        origin: impl Into<String>,
    ) -> Result<Frame, VisionError> {
        if image.typ() != opencv::core::CV_8UC3 {
            return Err(VisionError::BadFrame {
                reason: format!(
                    "expected an 8-bit 3-channel BGR image, got OpenCV type {}",
                    image.typ()
                ),
            });
        }
        if image.empty() {
            return Err(VisionError::BadFrame {
                reason: "empty image".into(),
            });
        }
        Ok(Frame {
            image,
            index,
            timestamp_ms,
            origin: origin.into(),
        })
    }

    /// Width in pixels.
    pub fn width_px(&self) -> u32 {
        self.image.cols().max(0) as u32
    }

    /// Height in pixels.
    pub fn height_px(&self) -> u32 {
        self.image.rows().max(0) as u32
    }

    /// The pixels as one packed BGR byte buffer, row by row (`height * width * 3` bytes):
    /// the image's own bytes when it is continuous (no copy), else a copy.
    pub fn bgr_bytes(&self) -> Result<std::borrow::Cow<'_, [u8]>, VisionError> {
        if self.image.is_continuous() {
            return Ok(std::borrow::Cow::Borrowed(
                self.image
                    .data_bytes()
                    .map_err(VisionError::cv("frame bytes"))?,
            ));
        }
        // a sub-view: a deep copy is continuous
        let m = self
            .image
            .try_clone()
            .map_err(VisionError::cv("clone frame"))?;
        Ok(std::borrow::Cow::Owned(
            m.data_bytes()
                .map_err(VisionError::cv("frame bytes"))?
                .to_vec(),
        ))
    }

    /// A deep copy.
    pub fn try_clone(&self) -> Result<Frame, VisionError> {
        Ok(Frame {
            image: self
                .image
                .try_clone()
                .map_err(VisionError::cv("clone frame"))?,
            index: self.index,
            timestamp_ms: self.timestamp_ms,
            origin: self.origin.clone(),
        })
    }
}

/// Where frames come from: a camera, image files, or the simulated camera.
pub trait FrameSource {
    /// The next frame, or `None` when the source is exhausted (the end of a
    /// file list; a camera never ends but may fail).
    fn next_frame(&mut self) -> Result<Option<Frame>, VisionError>;
}

impl<T: FrameSource + ?Sized> FrameSource for Box<T> {
    fn next_frame(&mut self) -> Result<Option<Frame>, VisionError> {
        (**self).next_frame()
    }
}

/// How a detection's centre was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// SIFT matches registered by a homography (RANSAC, then least squares on the inliers)
    SiftHomography,
    /// SIFT matches registered by a similarity, where the homography was
    /// left unsure by inliers on one part of the snapshot
    SiftSimilarity,
    /// SIFT: the SIFT paper's midpoint of the max and min matched x and y
    SiftMinMax,
    /// U-Net gradient-circle targets and the circle locator
    UnetCircles,
    /// the U-Net's detection, refined by aligning the class snapshot (`refine.rs`)
    UnetRefined,
}

impl Method {
    /// A word for pictures and listings: `sift`, `circles` or `refined`.
    pub fn how(self) -> &'static str {
        match self {
            Method::SiftHomography | Method::SiftSimilarity | Method::SiftMinMax => "sift",
            Method::UnetCircles => "circles",
            Method::UnetRefined => "refined",
        }
    }
}

/// One object found in a frame (image frame, see the module doc for conventions).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// class name, as in the config's `[[classes]]`
    pub class: String,
    /// centre of the object's top face (px, `[u, v]`)
    pub center_px: [f64; 2],
    /// direction of the long axis (deg, CCW on screen from +u, `(-180, 180]`)
    pub angle_deg: f64,
    /// confidence in `[0, 1]`
    pub score: f64,
    /// how `center_px` was found
    pub method: Method,
    /// SIFT only: the SIFT paper's centre (midpoint of the matched keypoints' extremes)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_minmax_px: Option<[f64; 2]>,
    /// SIFT only: number of homography inliers
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inliers: Option<usize>,
}

/// Finds objects in a frame.
pub trait Localizer {
    /// All objects found in `frame` (possibly none).
    fn locate(&mut self, frame: &Frame) -> Result<Vec<Detection>, VisionError>;
}

/// Wrap an angle in degrees to `(-180, 180]`.
pub fn wrap_deg(a: f64) -> f64 {
    let mut r = a % 360.0;
    if r <= -180.0 {
        r += 360.0;
    } else if r > 180.0 {
        r -= 360.0;
    }
    r
}

/// Smallest absolute difference of two angles (deg) for a class that looks
/// the same after `symmetry_deg` (180 for a bar, 360 for none).
pub fn angle_diff_deg(a: f64, b: f64, symmetry_deg: f64) -> f64 {
    let s = if symmetry_deg > 0.0 {
        symmetry_deg
    } else {
        360.0
    };
    let d = (a - b).rem_euclid(s);
    d.min(s - d)
}

/// The angle (deg, module convention) of an image-frame direction `(du, dv)`.
pub fn angle_of_px(du: f64, dv: f64) -> f64 {
    wrap_deg((-dv).atan2(du).to_degrees())
}

/// The angle convention of labels: `atan2(-dv, du)` in degrees, in (-180, 180].
pub fn label_angle_deg(center_px: [f64; 2], end_px: [f64; 2]) -> f64 {
    let a = (center_px[1] - end_px[1])
        .atan2(end_px[0] - center_px[0])
        .to_degrees();
    if a <= -180.0 { a + 360.0 } else { a }
}

/// Pick the end of a symmetric object's axis that labels use: for a class
/// with symmetry 180 degrees (or less) the end whose angle is in (-90, 90];
/// otherwise `end_px` itself. `end_px` and `other_end_px` are the two ends.
pub fn canonical_end(symmetry_deg: f64, end_px: [f64; 2], other_end_px: [f64; 2]) -> [f64; 2] {
    if symmetry_deg > 180.0 + 1e-9 {
        return end_px;
    }
    // the two ends are opposite through the centre
    let c = [
        0.5 * (end_px[0] + other_end_px[0]),
        0.5 * (end_px[1] + other_end_px[1]),
    ];
    let a = label_angle_deg(c, end_px);
    if a > -90.0 && a <= 90.0 {
        end_px
    } else {
        other_end_px
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_and_diff() {
        assert!((wrap_deg(190.0) + 170.0).abs() < 1e-9);
        assert!((wrap_deg(-180.0) - 180.0).abs() < 1e-9);
        assert!((angle_diff_deg(179.0, -179.0, 360.0) - 2.0).abs() < 1e-9);
        assert!((angle_diff_deg(10.0, 190.0, 180.0)).abs() < 1e-9);
        assert!((angle_diff_deg(10.0, 100.0, 180.0) - 90.0).abs() < 1e-9);
    }

    #[test]
    fn screen_angle_convention() {
        // +u is 0, up the screen (-v) is +90
        assert!(angle_of_px(1.0, 0.0).abs() < 1e-9);
        assert!((angle_of_px(0.0, -1.0) - 90.0).abs() < 1e-9);
        assert!((angle_of_px(0.0, 1.0) + 90.0).abs() < 1e-9);
    }

    #[test]
    fn frame_rejects_grey() {
        let m = Mat::new_rows_cols_with_default(4, 4, opencv::core::CV_8UC1, 0.into()).unwrap();
        assert!(matches!(
            Frame::new(m, 0, 0.0, "t"),
            Err(VisionError::BadFrame { .. })
        ));
        let m = Mat::new_rows_cols_with_default(4, 5, opencv::core::CV_8UC3, 7.into()).unwrap();
        let f = Frame::new(m, 0, 0.0, "t").unwrap();
        assert_eq!((f.width_px(), f.height_px()), (5, 4));
        assert_eq!(f.bgr_bytes().unwrap().len(), 60);
    }
}
