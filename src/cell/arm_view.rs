//! Where the arm hides the table from the camera.
//!
//! The cell no longer sends the arm home, out of the picture, before every
//! look: it looks with the arm where it stands (over the place spot, or
//! over the next part) and leaves out what the arm may cover. The arm's
//! body ([`ArmModel::body_capsules`], at the pose the estimate believes) is
//! cast from the camera's centre onto the table: each capsule's ends along
//! the camera's rays to the table plane, its radius at each end scaled as
//! that end is magnified, widened by a margin for the estimate's error and
//! the arm's own shadow. The base column is not cast: it stands where it
//! always does, in every look, home included. A part whose footprint comes within that silhouette is not seen
//! for what it is (a part partly covered is located off, or not at all),
//! so a look leaves it out.

use nalgebra::Vector3;

use crate::arm::kinematics::segment_closest;
use crate::arm::{ArmModel, Joints};

/// The silhouette is widened by this much all round (cm): the estimate's
/// error in the arm's pose (a few millimetres), the part of the arm the
/// capsules leave out (the wrist's gearbox, the gripper's cables) and the
/// arm's shadow under light from near the camera.
pub const SILHOUETTE_MARGIN_CM: f64 = 1.5;

/// Heights above this fraction of the camera's own are not cast (the ray
/// nearly parallel to the table would put the silhouette at infinity).
const TOP_FRACTION: f64 = 0.9;

/// The arm's silhouette on the table plane, seen from the camera's centre.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSilhouette {
    /// segments on the table plane (cm) and their half-widths at either
    /// end (cm), the margin included
    segments: Vec<([f64; 2], [f64; 2], f64, f64)>,
}

impl ArmSilhouette {
    /// The silhouette of the arm at `j` from a camera whose centre is at
    /// `camera_cm` (table frame). `None` when the camera is not above the
    /// arm (a part of the arm at or above 90 % of the camera's height: the
    /// silhouette could reach anywhere, and the caller must look from
    /// elsewhere).
    pub fn new(model: &ArmModel, j: &Joints, camera_cm: [f64; 3]) -> Option<ArmSilhouette> {
        let c = Vector3::new(camera_cm[0], camera_cm[1], camera_cm[2]);
        if !(c.z.is_finite() && c.z > 0.0) {
            return None;
        }
        let cast = |p: &Vector3<f64>| -> Option<([f64; 2], f64)> {
            if !p.z.is_finite() || p.z > c.z * TOP_FRACTION {
                return None;
            }
            let s = c.z / (c.z - p.z);
            let q = c + (p - c) * s;
            Some(([q.x, q.y], s))
        };
        let mut segments = Vec::new();
        // the first capsule is the base column (ArmModel::body_capsules)
        for (a, b, r) in model.body_capsules(j).into_iter().skip(1) {
            let (pa, sa) = cast(&a)?;
            let (pb, sb) = cast(&b)?;
            let m = SILHOUETTE_MARGIN_CM;
            segments.push((pa, pb, r * sa + m, r * sb + m));
        }
        Some(ArmSilhouette { segments })
    }

    /// Whether the silhouette comes within `radius_cm` of the table point
    /// `at` (cm): a part of that radius lying there may be covered.
    pub fn covers(&self, at: [f64; 2], radius_cm: f64) -> bool {
        let flat = |p: [f64; 2]| Vector3::new(p[0], p[1], 0.0);
        let p = flat(at);
        self.segments.iter().any(|&(a, b, wa, wb)| {
            let (d, _, t) = segment_closest(p, p, flat(a), flat(b));
            d <= wa + t * (wb - wa) + radius_cm
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::CellConfig;
    use crate::vision::calibration::TableMap;

    /// The embedded cell, its arm, and its camera's centre as the shipped
    /// calibration has it (above the workspace, about 33 cm up).
    fn setup() -> (CellConfig, ArmModel, [f64; 3]) {
        let cfg = CellConfig::default_cell().expect("embedded config");
        let model = ArmModel::from_config(&cfg);
        let map = TableMap::from_config(&cfg, std::path::Path::new("/")).expect("calibration");
        (cfg, model, map.camera_centre_cm())
    }

    #[test]
    fn at_home_the_arm_hides_no_part_of_the_workspace() {
        let (cfg, model, camera) = setup();
        let s = ArmSilhouette::new(&model, &cfg.home, camera).expect("cast");
        let mut covered = Vec::new();
        for i in 0..=30 {
            for k in 0..=20 {
                let p = [f64::from(i), f64::from(k)];
                if s.covers(p, 1.0) {
                    covered.push(p);
                }
            }
        }
        assert!(covered.is_empty(), "home hides {covered:?}");
    }

    #[test]
    fn over_a_part_the_gripper_hides_it_and_not_the_far_side() {
        let (cfg, model, camera) = setup();
        let tip = nalgebra::Point3::new(15.0, 12.0, 5.0);
        let j = model
            .ik_table(tip, -std::f64::consts::FRAC_PI_2)
            .expect("ik")
            .joints;
        let s = ArmSilhouette::new(&model, &j, camera).expect("cast");
        assert!(s.covers([15.0, 12.0], 1.0));
        // the body runs from the base (15, -4) to the part: the table to
        // either side and beyond is clear
        assert!(!s.covers([5.0, 16.0], 1.0));
        assert!(!s.covers([25.0, 16.0], 1.0));
        assert!(!s.covers([cfg.place_cm[0], cfg.place_cm[1]], 1.0));
    }

    #[test]
    fn an_arm_reaching_up_to_the_camera_cannot_be_cast() {
        let (_, model, _) = setup();
        let j = Joints {
            base_rad: 0.0,
            shoulder_rad: std::f64::consts::FRAC_PI_2,
            elbow_rad: 0.0,
            wrist_rad: 0.0,
            gripper_cm: 1.0,
        };
        // the arm stands 37 cm tall: a camera 30 cm up cannot cast it
        assert!(ArmSilhouette::new(&model, &j, [15.0, 10.0, 30.0]).is_none());
        assert!(ArmSilhouette::new(&model, &j, [15.0, 10.0, 80.0]).is_some());
    }

    #[test]
    fn the_silhouette_widens_from_one_end_of_a_capsule_to_the_other() {
        // 1 cm wide at (0, 0), 3 cm at (10, 0)
        let s = ArmSilhouette {
            segments: vec![([0.0, 0.0], [10.0, 0.0], 1.0, 3.0)],
        };
        assert!(s.covers([0.0, 0.9], 0.0));
        assert!(!s.covers([0.0, 1.1], 0.0));
        assert!(s.covers([5.0, 1.9], 0.0));
        assert!(!s.covers([5.0, 2.1], 0.0));
        assert!(s.covers([10.0, 2.9], 0.0));
        // beyond the end: from the end point, at the end's width
        assert!(s.covers([12.0, 0.0], 0.0));
        assert!(!s.covers([13.5, 0.0], 0.0));
        // a part's radius adds to the width
        assert!(s.covers([5.0, 2.1], 0.2));
    }
}
