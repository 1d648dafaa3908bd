//! The simulated camera as it really is: its true intrinsics, distortion
//! and pose (only the simulator and ground-truth code may read them), and
//! the chessboard poses of the calibration pictures.

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::CellConfig;

/// The camera as it really is (simulator only). Distortion is OpenCV's
/// five-coefficient model `(k1, k2, p1, p2, k3)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrueCamera {
    pub width_px: u32,
    pub height_px: u32,
    /// focal lengths (px)
    pub fx: f64,
    pub fy: f64,
    /// principal point (px)
    pub cx: f64,
    pub cy: f64,
    /// k1, k2, p1, p2, k3
    pub dist: [f64; 5],
    /// camera centre in the table frame (cm)
    pub position_cm: [f64; 3],
    /// camera -> table rotation (columns: camera x, y, z axes in the table frame)
    pub rotation: [[f64; 3]; 3],
}

impl TrueCamera {
    /// The nominal simulated camera for a cell: above the workspace centre,
    /// tilted a few degrees, `u` along table +x and `v` along table -y.
    /// `seed` perturbs focal length, principal point, distortion and pose a
    /// little (a camera is never exactly what its data sheet says).
    pub fn for_cell(cfg: &CellConfig, seed: u64) -> TrueCamera {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00ca_3e7a);
        let w = cfg.camera.width_px as f64;
        let h = cfg.camera.height_px as f64;
        let scale = w / 640.0;
        let f = 560.0 * scale * (1.0 + rng.gen_range(-0.03..0.03));
        let fy = f * (1.0 + rng.gen_range(-0.002..0.002));
        let cx = w / 2.0 + rng.gen_range(-8.0..8.0) * scale;
        let cy = h / 2.0 + rng.gen_range(-6.0..6.0) * scale;
        let dist = [
            -0.22 + rng.gen_range(-0.04..0.04),
            0.08 + rng.gen_range(-0.03..0.03),
            rng.gen_range(-0.001..0.001),
            rng.gen_range(-0.001..0.001),
            -0.02 + rng.gen_range(-0.01..0.01),
        ];
        let tilt = (6.0 + rng.gen_range(-2.0..2.0_f64)).to_radians();
        let roll = rng.gen_range(-1.5..1.5_f64).to_radians();
        let yaw = rng.gen_range(-1.0..1.0_f64).to_radians();
        // looking straight down: camera x = table x, camera y = table -y, camera z = table -z
        let down = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix()
            * down
            * Rotation3::from_axis_angle(&Vector3::x_axis(), tilt).matrix()
            * Rotation3::from_axis_angle(&Vector3::z_axis(), roll).matrix();
        let ws = &cfg.workspace;
        let target = Vector3::new(
            (ws.x_cm.min + ws.x_cm.max) / 2.0 + rng.gen_range(-0.5..0.5),
            (ws.y_cm.min + ws.y_cm.max) / 2.0 + rng.gen_range(-0.5..0.5),
            0.0,
        );
        let axis = r * Vector3::new(0.0, 0.0, 1.0);
        let height = 33.0 + rng.gen_range(-1.0..1.0);
        let t = height / -axis.z;
        let c = target - axis * t;
        let mut rotation = [[0.0; 3]; 3];
        for (i, row) in rotation.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = r[(i, j)];
            }
        }
        TrueCamera {
            width_px: cfg.camera.width_px,
            height_px: cfg.camera.height_px,
            fx: f,
            fy,
            cx,
            cy,
            dist,
            position_cm: [c.x, c.y, c.z],
            rotation,
        }
    }

    pub(super) fn r_wc(&self) -> Matrix3<f64> {
        let r = &self.rotation;
        Matrix3::new(
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
        )
    }

    pub(super) fn centre(&self) -> Vector3<f64> {
        Vector3::new(
            self.position_cm[0],
            self.position_cm[1],
            self.position_cm[2],
        )
    }

    /// Distort normalized coordinates ([`crate::vision::calibration::distort`]).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [xd, yd] = crate::vision::calibration::distort(self.dist, x, y);
        (xd, yd)
    }

    /// Undistort a pixel into normalized coordinates
    /// ([`crate::vision::calibration::undistort`]).
    pub fn undistort_px(&self, u: f64, v: f64) -> (f64, f64) {
        let [x, y] = crate::vision::calibration::undistort(
            self.dist,
            (u - self.cx) / self.fx,
            (v - self.cy) / self.fy,
        );
        (x, y)
    }

    /// The same camera with its sensor read out at `scale` of its size in
    /// each direction (a preview stream): the same view, fewer pixels.
    /// Pixel centres stay where they were: full-size pixel `u` is at
    /// `scale * (u + 0.5) - 0.5`.
    pub fn scaled(&self, scale: f64) -> TrueCamera {
        let at = |c: f64| scale * (c + 0.5) - 0.5;
        TrueCamera {
            width_px: ((self.width_px as f64 * scale).round() as u32).max(1),
            height_px: ((self.height_px as f64 * scale).round() as u32).max(1),
            fx: self.fx * scale,
            fy: self.fy * scale,
            cx: at(self.cx),
            cy: at(self.cy),
            ..*self
        }
    }

    /// TRUE pixel `[u, v]` of a point in the table frame (cm), or `None`
    /// behind the camera. Ground truth for tests and evaluation only.
    pub fn project(&self, p_cm: [f64; 3]) -> Option<[f64; 2]> {
        let pc =
            self.r_wc().transpose() * (Vector3::new(p_cm[0], p_cm[1], p_cm[2]) - self.centre());
        if pc.z <= 1e-6 {
            return None;
        }
        let (xd, yd) = self.distort(pc.x / pc.z, pc.y / pc.z);
        Some([self.fx * xd + self.cx, self.fy * yd + self.cy])
    }

    /// TRUE pixel of a table point on the table surface (z = 0).
    pub fn table_to_px(&self, x_cm: f64, y_cm: f64) -> Option<[f64; 2]> {
        self.project([x_cm, y_cm, 0.0])
    }

    /// Ray through a pixel: direction in the table frame (not normalized).
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let (x, y) = self.undistort_px(u, v);
        self.r_wc() * Vector3::new(x, y, 1.0)
    }
}

/// A chessboard pose for calibration pictures: board plane through `origin_cm`,
/// with its x (along the `cols` inner corners) and y axes as given (table frame).
#[derive(Debug, Clone, PartialEq)]
pub struct BoardPose {
    /// inner corners across (x) and down (y)
    pub cols: u32,
    pub rows: u32,
    pub square_cm: f64,
    /// table-frame position of the first inner corner (cm)
    pub origin_cm: [f64; 3],
    /// unit vectors of the board's x and y axes in the table frame
    pub x_axis: [f64; 3],
    pub y_axis: [f64; 3],
}

impl BoardPose {
    /// A board lying flat on the table, first inner corner at `(x, y)` cm,
    /// x axis along table +x, y axis along table -y (so the board reads
    /// upright in the picture).
    pub fn flat(cols: u32, rows: u32, square_cm: f64, x_cm: f64, y_cm: f64) -> BoardPose {
        BoardPose {
            cols,
            rows,
            square_cm,
            origin_cm: [x_cm, y_cm, 0.0],
            x_axis: [1.0, 0.0, 0.0],
            y_axis: [0.0, -1.0, 0.0],
        }
    }

    /// Table-frame position of inner corner `(i, j)` (cm).
    pub fn corner_cm(&self, i: u32, j: u32) -> [f64; 3] {
        let s = self.square_cm;
        let mut p = self.origin_cm;
        for (k, v) in p.iter_mut().enumerate() {
            *v += self.x_axis[k] * s * i as f64 + self.y_axis[k] * s * j as f64;
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scaled_camera_sees_the_same_point_at_the_scaled_pixel() {
        let cfg = CellConfig::default_cell().unwrap();
        let full = TrueCamera::for_cell(&cfg, 2);
        let half = full.scaled(0.5);
        assert_eq!((half.width_px, half.height_px), (320, 240));
        for p in [[5.0, 4.0, 0.0], [14.0, 12.0, 2.0], [24.0, 20.0, 0.5]] {
            let [u, v] = full.project(p).unwrap();
            let [uh, vh] = half.project(p).unwrap();
            assert!((uh - (0.5 * (u + 0.5) - 0.5)).abs() < 1e-9, "{p:?}");
            assert!((vh - (0.5 * (v + 0.5) - 0.5)).abs() < 1e-9, "{p:?}");
        }
    }
}
