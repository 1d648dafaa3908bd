//! Camera and table calibration, and the [`TableMap`] that turns pixels into
//! table centimetres.
//!
//! - Camera: chessboard corners (sub-pixel refined) in several views, then
//!   OpenCV's `calibrateCamera` (pinhole + five distortion coefficients);
//!   saved as `calibration/camera.toml`.
//! - Table: a chessboard lying on the table at a known position, or four or
//!   more marked points with known table cm; a homography from *undistorted*
//!   pixels to table cm (least squares), plus the camera pose from `solvePnP`
//!   so that points above the table (object tops) can be mapped too; saved as
//!   `calibration/table.toml`.
//!
//! Frames: image (px, u right, v down), table (cm, DESIGN.md).

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use opencv::calib3d;
use opencv::core::{
    Mat, MatTraitConst, Point2f, Point3f, Size, TermCriteria, TermCriteria_Type, Vector,
};
use opencv::imgproc;
use serde::{Deserialize, Serialize};

use super::VisionError;
use super::source::read_bgr;

/// A chessboard: inner corners across and down, square size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardSpec {
    pub cols: u32,
    pub rows: u32,
    pub square_mm: f64,
}

impl BoardSpec {
    /// Parse `COLSxROWS` (inner corners, e.g. `9x6`).
    pub fn parse(text: &str, square_mm: f64) -> Result<BoardSpec, VisionError> {
        let bad = |reason: String| VisionError::Setting {
            key: "--board".into(),
            reason,
        };
        let (a, b) = text
            .split_once(['x', 'X'])
            .ok_or_else(|| bad(format!("expected COLSxROWS such as 9x6, got `{text}`")))?;
        let cols: u32 = a
            .trim()
            .parse()
            .map_err(|_| bad(format!("`{a}` is not a corner count")))?;
        let rows: u32 = b
            .trim()
            .parse()
            .map_err(|_| bad(format!("`{b}` is not a corner count")))?;
        if cols < 3 || rows < 3 {
            return Err(bad(format!("{cols}x{rows}: at least 3x3 inner corners")));
        }
        if !(square_mm.is_finite() && square_mm > 0.0) {
            return Err(VisionError::Setting {
                key: "--square-mm".into(),
                reason: format!("must be a positive length, got {square_mm}"),
            });
        }
        Ok(BoardSpec {
            cols,
            rows,
            square_mm,
        })
    }

    fn size(&self) -> Size {
        Size::new(self.cols as i32, self.rows as i32)
    }

    /// Corner positions on the board (board units: mm), row by row.
    fn object_points(&self) -> Vector<Point3f> {
        let mut v = Vector::new();
        for j in 0..self.rows {
            for i in 0..self.cols {
                v.push(Point3f::new(
                    (i as f64 * self.square_mm) as f32,
                    (j as f64 * self.square_mm) as f32,
                    0.0,
                ));
            }
        }
        v
    }
}

/// Find the inner corners of a chessboard, refined to sub-pixel accuracy.
/// `None` when the board is not (fully) in the picture.
pub fn find_corners(image: &Mat, board: &BoardSpec) -> Result<Option<Vec<[f64; 2]>>, VisionError> {
    let cv = VisionError::cv;
    let mut grey = Mat::default();
    if image.channels() == 3 {
        imgproc::cvt_color_def(image, &mut grey, imgproc::COLOR_BGR2GRAY)
            .map_err(cv("cvtColor"))?;
    } else {
        grey = image.try_clone().map_err(cv("clone"))?;
    }
    let mut corners: Vector<Point2f> = Vector::new();
    let found = calib3d::find_chessboard_corners(
        &grey,
        board.size(),
        &mut corners,
        calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE,
    )
    .map_err(cv("findChessboardCorners"))?;
    if !found || corners.len() != (board.cols * board.rows) as usize {
        return Ok(None);
    }
    imgproc::corner_sub_pix(
        &grey,
        &mut corners,
        Size::new(11, 11),
        Size::new(-1, -1),
        TermCriteria::new(
            TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
            30,
            1e-4,
        )
        .map_err(cv("TermCriteria"))?,
    )
    .map_err(cv("cornerSubPix"))?;
    Ok(Some(
        corners.iter().map(|p| [p.x as f64, p.y as f64]).collect(),
    ))
}

/// The result of a camera calibration: intrinsics and distortion, and how well they fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraCalibration {
    pub width_px: u32,
    pub height_px: u32,
    /// focal lengths (px)
    pub fx: f64,
    pub fy: f64,
    /// principal point (px)
    pub cx: f64,
    pub cy: f64,
    /// OpenCV distortion coefficients k1, k2, p1, p2, k3
    pub dist: Vec<f64>,
    /// RMS reprojection error over all views (px)
    pub rms_px: f64,
    /// the views used and their RMS reprojection errors (px)
    #[serde(default)]
    pub views: Vec<ViewError>,
    /// images without a (complete) board, skipped
    #[serde(default)]
    pub views_rejected: Vec<String>,
    #[serde(default)]
    pub fixed_aspect: bool,
}

/// Reprojection error of one calibration view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewError {
    pub image: String,
    pub rms_px: f64,
}

fn term(count: i32, eps: f64) -> Result<TermCriteria, VisionError> {
    TermCriteria::new(
        TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
        count,
        eps,
    )
    .map_err(VisionError::cv("TermCriteria"))
}

/// Calibrate a camera from chessboard pictures. Pictures without a complete
/// board are listed in `views_rejected` and skipped; fewer than three usable
/// views is an error.
pub fn calibrate_camera(
    images: &[PathBuf],
    board: &BoardSpec,
    fix_aspect: bool,
) -> Result<CameraCalibration, VisionError> {
    let mut views = Vec::with_capacity(images.len());
    for path in images {
        views.push((path.display().to_string(), read_bgr(path)?));
    }
    calibrate_camera_views(&views, board, fix_aspect)
}

/// [`calibrate_camera`] on pictures already in memory (BGR), each with the
/// name its errors and its per-view figure give it: a simulated camera's
/// boards need no files.
pub fn calibrate_camera_views(
    views: &[(String, Mat)],
    board: &BoardSpec,
    fix_aspect: bool,
) -> Result<CameraCalibration, VisionError> {
    let cv = VisionError::cv;
    let mut obj: Vector<Vector<Point3f>> = Vector::new();
    let mut img: Vector<Vector<Point2f>> = Vector::new();
    let mut used = Vec::new();
    let mut rejected = Vec::new();
    let mut size: Option<Size> = None;
    for (name, m) in views {
        let s = m.size().map_err(cv("size"))?;
        if let Some(prev) = size
            && prev != s
        {
            return Err(VisionError::Image {
                path: PathBuf::from(name),
                reason: format!(
                    "is {}x{}, but {} is {}x{} (calibrate one camera resolution at a time)",
                    s.width, s.height, views[0].0, prev.width, prev.height
                ),
            });
        }
        size = Some(s);
        match find_corners(m, board)? {
            Some(c) => {
                img.push(
                    c.iter()
                        .map(|p| Point2f::new(p[0] as f32, p[1] as f32))
                        .collect(),
                );
                obj.push(board.object_points());
                used.push(name.clone());
            }
            None => {
                tracing::info!(image = %name, "no chessboard found, skipped");
                rejected.push(name.clone());
            }
        }
    }
    let Some(size) = size else {
        return Err(VisionError::CalibrationFailed {
            reason: "no images".into(),
        });
    };
    if used.len() < 3 {
        return Err(VisionError::CalibrationFailed {
            reason: format!(
                "a {}x{} board was found in only {} of {} images; at least 3 are needed",
                board.cols,
                board.rows,
                used.len(),
                views.len()
            ),
        });
    }
    let mut k = Mat::from_slice_2d(&[[1.0f64, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        .map_err(cv("eye"))?;
    let mut d = Mat::default();
    let mut rvecs: Vector<Mat> = Vector::new();
    let mut tvecs: Vector<Mat> = Vector::new();
    let mut sd_i = Mat::default();
    let mut sd_e = Mat::default();
    let mut per_view = Mat::default();
    let flags = if fix_aspect {
        calib3d::CALIB_FIX_ASPECT_RATIO
    } else {
        0
    };
    let rms = calib3d::calibrate_camera_extended(
        &obj,
        &img,
        size,
        &mut k,
        &mut d,
        &mut rvecs,
        &mut tvecs,
        &mut sd_i,
        &mut sd_e,
        &mut per_view,
        flags,
        term(30, f64::EPSILON)?,
    )
    .map_err(cv("calibrateCamera"))?;
    let at = |m: &Mat, r: i32, c: i32| -> Result<f64, VisionError> {
        m.at_2d::<f64>(r, c).copied().map_err(cv("read matrix"))
    };
    let mut dist = Vec::new();
    for i in 0..(d.total() as i32) {
        dist.push(*d.at::<f64>(i).map_err(cv("read distortion"))?);
    }
    let mut views = Vec::new();
    for (i, name) in used.iter().enumerate() {
        views.push(ViewError {
            image: name.clone(),
            rms_px: *per_view
                .at::<f64>(i as i32)
                .map_err(cv("per-view errors"))?,
        });
    }
    Ok(CameraCalibration {
        width_px: size.width as u32,
        height_px: size.height as u32,
        fx: at(&k, 0, 0)?,
        fy: at(&k, 1, 1)?,
        cx: at(&k, 0, 2)?,
        cy: at(&k, 1, 2)?,
        dist,
        rms_px: rms,
        views,
        views_rejected: rejected,
        fixed_aspect: fix_aspect,
    })
}

fn read_toml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, VisionError> {
    let text = std::fs::read_to_string(path).map_err(|e| VisionError::Calibration {
        file: path.to_path_buf(),
        key: String::new(),
        reason: format!("cannot read: {e} (make it with `pickcell calibrate`)"),
    })?;
    let de = toml::Deserializer::new(&text);
    serde_path_to_error::deserialize(de).map_err(|e| VisionError::Calibration {
        file: path.to_path_buf(),
        key: e.path().to_string(),
        reason: e.inner().message().trim().to_string(),
    })
}

fn write_toml<T: Serialize>(path: &Path, header: &str, value: &T) -> Result<(), VisionError> {
    let body = toml::to_string_pretty(value).map_err(|e| VisionError::Calibration {
        file: path.to_path_buf(),
        key: String::new(),
        reason: e.to_string(),
    })?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| VisionError::Calibration {
            file: path.to_path_buf(),
            key: String::new(),
            reason: format!("cannot create folder: {e}"),
        })?;
    }
    let mut text = String::new();
    for line in header.lines() {
        text.push_str("# ");
        text.push_str(line);
        text.push('\n');
    }
    text.push_str(&body);
    std::fs::write(path, text).map_err(|e| VisionError::Calibration {
        file: path.to_path_buf(),
        key: String::new(),
        reason: format!("cannot write: {e}"),
    })
}

impl CameraCalibration {
    /// Load `camera.toml`.
    pub fn load(path: &Path) -> Result<CameraCalibration, VisionError> {
        let c: CameraCalibration = read_toml(path)?;
        let bad = |key: &str, reason: String| VisionError::Calibration {
            file: path.to_path_buf(),
            key: key.into(),
            reason,
        };
        for (key, v) in [("fx", c.fx), ("fy", c.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(
                    key,
                    format!("must be a positive focal length, got {v}"),
                ));
            }
        }
        if !(c.cx.is_finite() && c.cy.is_finite()) {
            return Err(bad("cx", "principal point must be finite".into()));
        }
        if !matches!(c.dist.len(), 4 | 5 | 8) || c.dist.iter().any(|d| !d.is_finite()) {
            return Err(bad(
                "dist",
                format!("need 4, 5 or 8 finite coefficients, got {:?}", c.dist),
            ));
        }
        Ok(c)
    }

    /// Save as TOML with a header saying how it was made.
    pub fn save(&self, path: &Path, header: &str) -> Result<(), VisionError> {
        write_toml(path, header, self)
    }

    fn coeffs(&self) -> [f64; 5] {
        let mut d = [0.0; 5];
        for (i, v) in self.dist.iter().take(5).enumerate() {
            d[i] = *v;
        }
        d
    }

    /// The camera matrix as an OpenCV `Mat` (3x3, f64).
    pub fn camera_matrix(&self) -> Result<Mat, VisionError> {
        Mat::from_slice_2d(&[
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ])
        .map_err(VisionError::cv("camera matrix"))
    }

    /// The distortion coefficients as an OpenCV `Mat` (1xN, f64).
    pub fn dist_mat(&self) -> Result<Mat, VisionError> {
        Mat::from_slice(&self.dist)
            .and_then(|m| m.try_clone())
            .map_err(VisionError::cv("distortion"))
    }

    /// Distort normalized coordinates (OpenCV's model, first five coefficients).
    pub fn distort_normalized(&self, x: f64, y: f64) -> [f64; 2] {
        distort(self.coeffs(), x, y)
    }

    /// A (distorted) pixel -> normalized undistorted coordinates.
    pub fn undistort_normalized(&self, u: f64, v: f64) -> [f64; 2] {
        undistort(
            self.coeffs(),
            (u - self.cx) / self.fx,
            (v - self.cy) / self.fy,
        )
    }

    /// A (distorted) pixel -> the undistorted pixel of an ideal pinhole camera
    /// with the same camera matrix.
    pub fn undistort_px(&self, px: [f64; 2]) -> [f64; 2] {
        let [x, y] = self.undistort_normalized(px[0], px[1]);
        [self.fx * x + self.cx, self.fy * y + self.cy]
    }

    /// An undistorted pixel -> the (distorted) pixel the camera sees.
    pub fn distort_px(&self, px: [f64; 2]) -> [f64; 2] {
        let x = (px[0] - self.cx) / self.fx;
        let y = (px[1] - self.cy) / self.fy;
        let [xd, yd] = self.distort_normalized(x, y);
        [self.fx * xd + self.cx, self.fy * yd + self.cy]
    }
}

/// One marked point for a table calibration: a pixel and its table position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarkedPoint {
    /// pixel in the (distorted) picture
    pub px: [f64; 2],
    /// table position (cm)
    pub table_cm: [f64; 2],
}

/// Read marked points: one per line, `u_px v_px x_cm y_cm` (spaces or
/// commas), `#` starts a comment.
pub fn read_points(path: &Path) -> Result<Vec<MarkedPoint>, VisionError> {
    let text = std::fs::read_to_string(path).map_err(|e| VisionError::Calibration {
        file: path.to_path_buf(),
        key: String::new(),
        reason: format!("cannot read: {e}"),
    })?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let nums: Result<Vec<f64>, _> = line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|s| !s.is_empty())
            .map(|s| s.parse::<f64>())
            .collect();
        match nums {
            Ok(n) if n.len() == 4 && n.iter().all(|v| v.is_finite()) => out.push(MarkedPoint {
                px: [n[0], n[1]],
                table_cm: [n[2], n[3]],
            }),
            _ => {
                return Err(VisionError::Calibration {
                    file: path.to_path_buf(),
                    key: format!("line {}", i + 1),
                    reason: format!("expected `u_px v_px x_cm y_cm`, got `{line}`"),
                });
            }
        }
    }
    Ok(out)
}

/// Where a chessboard lies on the table: its first inner corner (the one
/// nearest the picture's top-left) and the table direction of its x axis
/// (along the first row of corners). Its y axis is the x axis turned
/// clockwise by 90 degrees seen from above (table -y when x is table +x).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardOnTable {
    pub board: BoardSpec,
    pub origin_cm: [f64; 2],
    pub x_axis_deg: f64,
}

impl BoardOnTable {
    /// Table position (cm) of inner corner `(i, j)`.
    pub fn corner_cm(&self, i: u32, j: u32) -> [f64; 2] {
        let s = self.board.square_mm / 10.0;
        let (sn, cs) = self.x_axis_deg.to_radians().sin_cos();
        let (a, b) = (i as f64 * s, j as f64 * s);
        [
            self.origin_cm[0] + a * cs + b * sn,
            self.origin_cm[1] + a * sn - b * cs,
        ]
    }
}

/// The table calibration: homography from undistorted pixels to table cm, the
/// camera pose, and the fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableCalibration {
    /// 3x3 homography, row by row: undistorted px (homogeneous) -> table cm
    pub homography: [[f64; 3]; 3],
    /// camera centre in the table frame (cm)
    pub camera_position_cm: [f64; 3],
    /// camera -> table rotation, row by row (columns: camera axes in the table frame)
    pub camera_rotation: [[f64; 3]; 3],
    /// RMS and max distance between mapped and known points (mm)
    pub residual_rms_mm: f64,
    pub residual_max_mm: f64,
    /// how many points the fit used
    pub points: usize,
}

/// Fit the table calibration to marked points (>= 4, pixels in the distorted picture).
pub fn calibrate_table(
    cam: &CameraCalibration,
    points: &[MarkedPoint],
) -> Result<TableCalibration, VisionError> {
    let cv = VisionError::cv;
    if points.len() < 4 {
        return Err(VisionError::CalibrationFailed {
            reason: format!("{} points; a homography needs at least 4", points.len()),
        });
    }
    let und: Vec<[f64; 2]> = points.iter().map(|p| cam.undistort_px(p.px)).collect();
    // f64 inputs for accuracy
    let src64 = Mat::from_exact_iter(und.iter().map(|p| opencv::core::Point2d::new(p[0], p[1])))
        .map_err(cv("points"))?;
    let dst64 = Mat::from_exact_iter(
        points
            .iter()
            .map(|p| opencv::core::Point2d::new(p.table_cm[0], p.table_cm[1])),
    )
    .map_err(cv("points"))?;
    let h = calib3d::find_homography(&src64, &dst64, &mut opencv::core::no_array(), 0, 3.0)
        .map_err(cv("findHomography"))?;
    if h.empty() {
        return Err(VisionError::CalibrationFailed {
            reason: "the points are degenerate (collinear?)".into(),
        });
    }
    let mut hm = [[0.0; 3]; 3];
    for (r, row) in hm.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = *h
                .at_2d::<f64>(r as i32, c as i32)
                .map_err(cv("homography"))?;
        }
    }
    let hmat = to_matrix(&hm);
    let mut sq = 0.0;
    let mut max: f64 = 0.0;
    for (p, u) in points.iter().zip(&und) {
        let q = apply_h(&hmat, *u);
        let e = (q[0] - p.table_cm[0]).hypot(q[1] - p.table_cm[1]) * 10.0;
        sq += e * e;
        max = max.max(e);
    }
    // camera pose from the same points (z = 0 on the table)
    let obj: Vector<Point3f> = points
        .iter()
        .map(|p| Point3f::new(p.table_cm[0] as f32, p.table_cm[1] as f32, 0.0))
        .collect();
    let img: Vector<Point2f> = points
        .iter()
        .map(|p| Point2f::new(p.px[0] as f32, p.px[1] as f32))
        .collect();
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    let ok = calib3d::solve_pnp(
        &obj,
        &img,
        &cam.camera_matrix()?,
        &cam.dist_mat()?,
        &mut rvec,
        &mut tvec,
        false,
        calib3d::SOLVEPNP_IPPE,
    )
    .map_err(cv("solvePnP"))?;
    if !ok {
        return Err(VisionError::CalibrationFailed {
            reason: "solvePnP found no camera pose".into(),
        });
    }
    // refine the pose (Levenberg-Marquardt)
    calib3d::solve_pnp_refine_lm(
        &obj,
        &img,
        &cam.camera_matrix()?,
        &cam.dist_mat()?,
        &mut rvec,
        &mut tvec,
        term(50, 1e-12)?,
    )
    .map_err(cv("solvePnPRefineLM"))?;
    let mut rmat = Mat::default();
    calib3d::rodrigues(&rvec, &mut rmat, &mut opencv::core::no_array()).map_err(cv("Rodrigues"))?;
    let mut r_cw = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            r_cw[(r, c)] = *rmat
                .at_2d::<f64>(r as i32, c as i32)
                .map_err(cv("rotation"))?;
        }
    }
    let t = Vector3::new(
        *tvec.at::<f64>(0).map_err(cv("tvec"))?,
        *tvec.at::<f64>(1).map_err(cv("tvec"))?,
        *tvec.at::<f64>(2).map_err(cv("tvec"))?,
    );
    let r_wc = r_cw.transpose();
    let centre = -(r_wc * t);
    let mut rot = [[0.0; 3]; 3];
    for (r, row) in rot.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = r_wc[(r, c)];
        }
    }
    Ok(TableCalibration {
        homography: hm,
        camera_position_cm: [centre.x, centre.y, centre.z],
        camera_rotation: rot,
        residual_rms_mm: (sq / points.len() as f64).sqrt(),
        residual_max_mm: max,
        points: points.len(),
    })
}

/// Table calibration from a picture of a chessboard lying on the table.
pub fn calibrate_table_board(
    cam: &CameraCalibration,
    image: &Mat,
    image_name: &Path,
    board: &BoardOnTable,
) -> Result<TableCalibration, VisionError> {
    let corners = find_corners(image, &board.board)?.ok_or_else(|| VisionError::Image {
        path: image_name.to_path_buf(),
        reason: format!(
            "no complete {}x{} chessboard found",
            board.board.cols, board.board.rows
        ),
    })?;
    let (cols, rows) = (board.board.cols as usize, board.board.rows as usize);
    // OpenCV may start from either end; the origin is the corner nearest the top-left
    let first = corners[0];
    let last = corners[cols * rows - 1];
    let reversed = first[0] + first[1] > last[0] + last[1];
    let mut points = Vec::with_capacity(cols * rows);
    for (k, px) in corners.iter().enumerate() {
        let k = if reversed { cols * rows - 1 - k } else { k };
        let (i, j) = ((k % cols) as u32, (k / cols) as u32);
        points.push(MarkedPoint {
            px: *px,
            table_cm: board.corner_cm(i, j),
        });
    }
    calibrate_table(cam, &points)
}

fn to_matrix(h: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::new(
        h[0][0], h[0][1], h[0][2], h[1][0], h[1][1], h[1][2], h[2][0], h[2][1], h[2][2],
    )
}

fn apply_h(h: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    let q = h * Vector3::new(p[0], p[1], 1.0);
    [q.x / q.z, q.y / q.z]
}

impl TableCalibration {
    /// Load `table.toml`.
    pub fn load(path: &Path) -> Result<TableCalibration, VisionError> {
        let t: TableCalibration = read_toml(path)?;
        if to_matrix(&t.homography).try_inverse().is_none() {
            return Err(VisionError::Calibration {
                file: path.to_path_buf(),
                key: "homography".into(),
                reason: "is singular".into(),
            });
        }
        Ok(t)
    }

    /// Save as TOML with a header saying how it was made.
    pub fn save(&self, path: &Path, header: &str) -> Result<(), VisionError> {
        write_toml(path, header, self)
    }
}

/// Pixel <-> table cm: undistort, then the homography (table surface), or the
/// camera ray for points above the table.
#[derive(Debug, Clone)]
pub struct TableMap {
    pub camera: CameraCalibration,
    pub table: TableCalibration,
    h: Matrix3<f64>,
    h_inv: Matrix3<f64>,
    r_wc: Matrix3<f64>,
    centre: Vector3<f64>,
}

impl TableMap {
    pub fn new(
        camera: CameraCalibration,
        table: TableCalibration,
    ) -> Result<TableMap, VisionError> {
        let h = to_matrix(&table.homography);
        let h_inv = h
            .try_inverse()
            .ok_or_else(|| VisionError::CalibrationFailed {
                reason: "table homography is singular".into(),
            })?;
        let r_wc = to_matrix(&table.camera_rotation);
        let c = table.camera_position_cm;
        Ok(TableMap {
            camera,
            table,
            h,
            h_inv,
            r_wc,
            centre: Vector3::new(c[0], c[1], c[2]),
        })
    }

    /// Load both calibration files (paths from the config's `[camera]`).
    pub fn load(camera_file: &Path, table_file: &Path) -> Result<TableMap, VisionError> {
        TableMap::new(
            CameraCalibration::load(camera_file)?,
            TableCalibration::load(table_file)?,
        )
    }

    /// The calibration files the config names (`camera.calibration`,
    /// `camera.table_calibration`), relative paths from `root`.
    pub fn from_config(
        cfg: &crate::config::CellConfig,
        root: &Path,
    ) -> Result<TableMap, VisionError> {
        TableMap::load(
            &root.join(&cfg.camera.calibration),
            &root.join(&cfg.camera.table_calibration),
        )
    }

    /// A pixel of the picture -> table cm on the table surface (z = 0).
    pub fn px_to_table(&self, px: [f64; 2]) -> [f64; 2] {
        apply_h(&self.h, self.camera.undistort_px(px))
    }

    /// A table point on the surface (cm) -> the pixel of the picture.
    pub fn table_to_px(&self, cm: [f64; 2]) -> [f64; 2] {
        self.camera.distort_px(apply_h(&self.h_inv, cm))
    }

    /// A table-frame point (cm, any height) -> the pixel of the picture;
    /// `None` when it is behind the camera.
    pub fn project(&self, p_cm: [f64; 3]) -> Option<[f64; 2]> {
        let q = self.r_wc.transpose() * (Vector3::new(p_cm[0], p_cm[1], p_cm[2]) - self.centre);
        if q.z.is_nan() || q.z <= 1e-9 {
            return None;
        }
        let [xd, yd] = self.camera.distort_normalized(q.x / q.z, q.y / q.z);
        Some([
            self.camera.fx * xd + self.camera.cx,
            self.camera.fy * yd + self.camera.cy,
        ])
    }

    /// The camera's optical centre in the table frame (cm).
    pub fn camera_centre_cm(&self) -> [f64; 3] {
        [self.centre.x, self.centre.y, self.centre.z]
    }

    /// Distance from the camera centre to a table-frame point (cm).
    pub fn distance_cm(&self, p_cm: [f64; 3]) -> f64 {
        (Vector3::new(p_cm[0], p_cm[1], p_cm[2]) - self.centre).norm()
    }

    /// A pixel -> its ray: the camera centre and the unit direction
    /// through the pixel (table frame); `None` for a pixel with no finite
    /// ray.
    pub fn ray(&self, px: [f64; 2]) -> Option<([f64; 3], [f64; 3])> {
        let [x, y] = self.camera.undistort_normalized(px[0], px[1]);
        let d = self.r_wc * Vector3::new(x, y, 1.0);
        let n = d.norm();
        if !n.is_finite() || n < 1e-12 {
            return None;
        }
        let d = d / n;
        Some((self.camera_centre_cm(), [d.x, d.y, d.z]))
    }

    /// A pixel -> the table point (cm) at height `z_cm` above the table on
    /// that pixel's ray (for object tops). `None` if the ray misses the plane.
    pub fn px_to_table_at(&self, px: [f64; 2], z_cm: f64) -> Option<[f64; 2]> {
        let [x, y] = self.camera.undistort_normalized(px[0], px[1]);
        let d = self.r_wc * Vector3::new(x, y, 1.0);
        if d.z.abs() < 1e-9 {
            return None;
        }
        let t = (z_cm - self.centre.z) / d.z;
        if t <= 0.0 {
            return None;
        }
        let p = self.centre + d * t;
        Some([p.x, p.y])
    }
}

/// OpenCV's lens model on normalized coordinates, with the coefficients
/// `[k1, k2, p1, p2, k3]`: the one distortion of pickcell, used by the
/// calibration and by the simulated camera alike.
pub fn distort(dist: [f64; 5], x: f64, y: f64) -> [f64; 2] {
    let [k1, k2, p1, p2, k3] = dist;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    [
        x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    ]
}

/// The inverse of [`distort`]: distorted normalized coordinates back to
/// undistorted ones, by fixed-point iteration until the step is below
/// 1e-12 (at most 50 steps).
pub fn undistort(dist: [f64; 5], xd: f64, yd: f64) -> [f64; 2] {
    let (mut x, mut y) = (xd, yd);
    for _ in 0..50 {
        let [dx, dy] = distort(dist, x, y);
        let (ex, ey) = (xd - dx, yd - dy);
        x += ex;
        y += ey;
        if ex.abs() < 1e-12 && ey.abs() < 1e-12 {
            break;
        }
    }
    [x, y]
}
