//! Where the motor calibration by the marker runs its pulses: a pose from
//! which the camera sees the ball move with every joint over the whole of
//! its pulses, the arm never hides the ball, and the fingers stay off the
//! table and out of the keep-out zones ([`marker_plan`]). Also where the
//! model puts the ball that measures each joint, which the probe
//! ([`super::marker_cal::MarkerProbe`]) shares.

use nalgebra::{Point3, Vector3};

use super::measure::{CalibrationPlan, MeasureError};
use crate::arm::kinematics::segment_distance;
use crate::arm::{ArmModel, Joints, MOTORS};
use crate::config::{CellConfig, FingerMarker, MOTOR_NAMES, MarkerConfig, MotorModelConfig};
use crate::vision::calibration::TableMap;

/// The long calibration pulse with the marker per joint (deg): shorter than
/// with `SIM POSE` (30), so that the ball stays in view and the fingers off
/// the table over all the pulses. (A longer one for the wrist, which moves
/// the ball least, fits the shipped cell only at 12 deg, from a pose where
/// the ball moves less per degree; it measured the wrist worse.)
pub const MARKER_LONG_DEG: [f64; 4] = [9.0; 4];

/// How many times each joint's pulses run with the marker (see
/// [`CalibrationPlan::repeats`]): the pulses are short, and each one's
/// travel scatters by the motors' move-to-move noise (docs/marker.md: the
/// worst rate error over 20 twins went from 9.8 % with one round to 6.9 %
/// with five).
pub const MARKER_REPEATS: usize = 5;

/// The pose search allows for the real rates being this much faster than
/// the nominal ones (the pulses are timed from the nominal model).
const RATE_MARGIN: f64 = 1.25;

/// Least movement of the ball in the picture per degree of any joint, over
/// the joint's pulses, for a pose to be used (px/deg).
pub const MIN_PX_PER_DEG: f64 = 0.3;

/// Least movement of the finger marker in the picture per cm of the
/// gripper's opening, over its pulses (px/cm).
pub const MIN_PX_PER_CM: f64 = 3.0;

/// Lowest any part of the chain, the fingertips and the ball may come over
/// the calibration pulses (cm above the table).
const CLEAR_CM: f64 = 3.0;

/// The pulses keep this far inside the configured joint limits (deg): the
/// real end stops are not known to better than a few degrees.
const LIMIT_MARGIN_DEG: f64 = 5.0;

/// The whole ball must show this far inside the picture's edges (px): a
/// ball the edge cuts has its centroid pulled inward. (With only its centre
/// 25 px inside, the ball was cut at the wrist's and elbow's shipped poses,
/// and the shoulder's rates came out up to 6.9 % low over 20 twins; with
/// the whole ball inside, within 3.8 %.)
const EDGE_PX: f64 = 25.0;

/// The ball must stay this far from the camera (cm): nearer, it fills the
/// search window.
pub const MIN_CAMERA_CM: f64 = 10.0;

/// Where the model puts the ball that measures joint `i` (the finger marker
/// for the gripper, if there is one; the gripper marker otherwise), table
/// cm, for joints `j`.
pub(crate) fn ball_table(arm: &ArmModel, mk: &MarkerConfig, i: usize, j: &Joints) -> [f64; 3] {
    match finger_for(mk, i) {
        Some(f) => arm.finger_marker_table(j, f.radius_cm),
        None => arm.marker_table(j, mk.offset_cm),
    }
}

/// The finger marker, if it is the ball that measures joint `i` (the
/// gripper, on a cell that has one).
pub(crate) fn finger_for(mk: &MarkerConfig, i: usize) -> Option<FingerMarker> {
    mk.finger.filter(|_| i == 4)
}

/// Whether the pose is safe for the calibration and the camera sees the
/// ball whole.
fn usable(arm: &ArmModel, map: &TableMap, mk: &MarkerConfig, j: &Joints) -> bool {
    unusable(arm, map, mk, j).is_none()
}

/// Why the pose is not usable, if it is not.
fn unusable(arm: &ArmModel, map: &TableMap, mk: &MarkerConfig, j: &Joints) -> Option<&'static str> {
    let a = j.to_array();
    let margin = LIMIT_MARGIN_DEG.to_radians();
    if (0..4).any(|i| {
        let r = arm.limits.rotary_rad[i];
        a[i] < r.min + margin || a[i] > r.max - margin
    }) {
        return Some("joint limit");
    }
    let (sb, cb) = j.base_rad.sin_cos();
    let chain = arm.planar_chain(j);
    let m = arm.marker_table(j, mk.offset_cm);
    let m = Vector3::new(m[0], m[1], m[2]);
    let pts: Vec<Point3<f64>> = chain[1..]
        .iter()
        .map(|&(r, z)| arm.base_to_table(Point3::new(r * cb, r * sb, z)))
        .chain(std::iter::once(Point3::from(m)))
        .collect();
    if pts.iter().any(|p| p.z < CLEAR_CM) {
        return Some("low");
    }
    if pts.iter().any(|p| arm.keepout_at(*p).is_some()) {
        return Some("keep-out");
    }
    ball_unseen(arm, map, j, m, mk.radius_cm)
}

/// Why the camera cannot see a ball of `radius_cm` at `m` (table cm) with
/// the arm at `j`, if it cannot: not wholly in view ([`EDGE_PX`]), too near
/// the camera, or hidden by the arm (its centre, or more than one of eight
/// rim points).
fn ball_unseen(
    arm: &ArmModel,
    map: &TableMap,
    j: &Joints,
    m: Vector3<f64>,
    radius_cm: f64,
) -> Option<&'static str> {
    let Some(px) = map.project([m.x, m.y, m.z]) else {
        return Some("behind the camera");
    };
    let (w, h) = (map.camera.width_px as f64, map.camera.height_px as f64);
    // the whole ball, and EDGE_PX more, inside the picture
    let e = EDGE_PX + map.camera.fx * radius_cm / map.distance_cm([m.x, m.y, m.z]).max(1.0);
    if !(px[0] >= e && px[0] <= w - e && px[1] >= e && px[1] <= h - e) {
        return Some("out of view");
    }
    let c = map.camera_centre_cm();
    let c = Vector3::new(c[0], c[1], c[2]);
    if (c - m).norm() < MIN_CAMERA_CM {
        return Some("near the camera");
    }
    let Some(d) = (c - m).try_normalize(1e-9) else {
        return Some("at the camera");
    };
    let u = d
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::x);
    let v = d.cross(&u);
    let parts = arm.body_capsules(j);
    let rim = (0..8).map(|k| {
        let a = k as f64 * std::f64::consts::FRAC_PI_4;
        m + (u * a.cos() + v * a.sin()) * radius_cm
    });
    let hidden = |from: Vector3<f64>| {
        parts
            .iter()
            .any(|&(a, b, r)| segment_distance(from, c, a, b) <= r + 0.1)
    };
    if hidden(m + d * radius_cm) || rim.filter(|p| hidden(*p)).count() > 1 {
        return Some("hidden");
    }
    None
}

/// Why the finger marker cannot measure the gripper at `j`, if it cannot:
/// unseen, or below the clearance.
fn finger_unusable(
    arm: &ArmModel,
    map: &TableMap,
    f: &FingerMarker,
    j: &Joints,
) -> Option<&'static str> {
    let p = arm.finger_marker_table(j, f.radius_cm);
    if p[2] < CLEAR_CM {
        return Some("low");
    }
    ball_unseen(arm, map, j, Vector3::new(p[0], p[1], p[2]), f.radius_cm)
}

/// How far the ball that measures joint `i` moves in the picture (px) per
/// degree of a rotary joint, or per cm of the gripper (the finger marker).
fn px_per_unit(arm: &ArmModel, map: &TableMap, mk: &MarkerConfig, j: &Joints, i: usize) -> f64 {
    let ball = |j: &Joints| ball_table(arm, mk, i, j);
    // per degree of a rotary joint, per cm (here per 0.1 cm, times ten) of
    // the gripper
    let (step, scale) = if i == 4 {
        (0.1, 10.0)
    } else {
        (1f64.to_radians(), 1.0)
    };
    let mut a = j.to_array();
    let p0 = map.project(ball(j));
    a[i] += step;
    let p1 = map.project(ball(&Joints::from_array(a)));
    match (p0, p1) {
        (Some(p), Some(q)) => scale * (p[0] - q[0]).hypot(p[1] - q[1]),
        _ => 0.0,
    }
}

/// The calibration plan for measuring by the marker: for each joint, the
/// pose on a 10-degree grid where the camera sees the ball move most with
/// that joint (its least px/deg over the pulses, at least
/// [`MIN_PX_PER_DEG`]), with the ball in view, unhidden and at least
/// [`MIN_CAMERA_CM`] from the camera, and the arm clear of the table
/// ([`CLEAR_CM`]) and the keep-out zones over the whole of the pulses,
/// allowing for rates up to 25 % above nominal. With a finger marker the
/// gripper gets a pose too, where the finger ball stays in view, unhidden
/// and 3 cm above the table over the gripper's pulses and moves at least
/// [`MIN_PX_PER_CM`]; without one the gripper is not measured and its
/// pose is the base's.
pub fn marker_plan(
    cfg: &CellConfig,
    map: &TableMap,
    nominal: &MotorModelConfig,
) -> Result<CalibrationPlan, MeasureError> {
    let arm = ArmModel::from_config(cfg);
    let mk = &cfg.marker;
    let deg = |d: i32| (d as f64).to_radians();
    let mut plan = CalibrationPlan::new([cfg.home; MOTORS], MARKER_LONG_DEG, nominal);
    plan.repeats = MARKER_REPEATS;
    let mut best: [Option<(f64, Joints)>; MOTORS] = [None; MOTORS];
    let measured = if mk.finger.is_some() {
        MOTORS
    } else {
        MOTORS - 1
    };
    let mut tried = 0usize;
    for b in (-40..=40).step_by(10) {
        for s in (0..=120).step_by(10) {
            for e in (-130..=100).step_by(10) {
                for w in (-100..=20).step_by(10) {
                    tried += 1;
                    let pose = Joints {
                        base_rad: deg(b),
                        shoulder_rad: deg(s),
                        elbow_rad: deg(e),
                        wrist_rad: deg(w),
                        gripper_cm: cfg.home.gripper_cm,
                    };
                    if !usable(&arm, map, mk, &pose) {
                        continue;
                    }
                    for (i, slot) in best.iter_mut().enumerate().take(measured) {
                        if let Some(score) = sweep_score(&arm, map, mk, &plan, &pose, i)
                            && slot.is_none_or(|(s, _)| score > s)
                        {
                            *slot = Some((score, pose));
                        }
                    }
                }
            }
        }
    }
    for i in 0..measured {
        let Some((_, pose)) = best[i] else {
            let (ball, least) = if i == 4 {
                ("finger marker", format!("{MIN_PX_PER_CM} px/cm"))
            } else {
                ("marker", format!("{MIN_PX_PER_DEG} px/deg"))
            };
            return Err(MeasureError::NoPose(format!(
                "none of {tried} poses keeps the {ball} in view and unhidden while the {} moves it at least {least}, with the arm {CLEAR_CM} cm above the table over the pulses: check [marker], [table] and the camera calibration",
                MOTOR_NAMES[i]
            )));
        };
        plan.poses[i] = pose;
    }
    if measured < MOTORS {
        plan.poses[MOTORS - 1] = plan.poses[0];
    }
    Ok(plan)
}

/// Joint `i`'s least px/deg over its pulses from `pose`; `None` if any
/// pose on the way is not usable.
fn sweep_score(
    arm: &ArmModel,
    map: &TableMap,
    mk: &MarkerConfig,
    plan: &CalibrationPlan,
    pose: &Joints,
    i: usize,
) -> Option<f64> {
    const SAMPLES: usize = 8;
    let (lo, hi) = plan.excursion(i);
    let (lo, hi) = (lo * RATE_MARGIN, hi * RATE_MARGIN);
    let mut least = f64::INFINITY;
    for k in 0..=SAMPLES {
        let mut a = pose.to_array();
        a[i] += lo + (hi - lo) * k as f64 / SAMPLES as f64;
        let j = Joints::from_array(a);
        if !usable(arm, map, mk, &j) {
            return None;
        }
        if i == 4 {
            let f = mk.finger.as_ref()?;
            if finger_unusable(arm, map, f, &j).is_some() {
                return None;
            }
        }
        least = least.min(px_per_unit(arm, map, mk, &j, i));
    }
    let floor = if i == 4 {
        MIN_PX_PER_CM
    } else {
        MIN_PX_PER_DEG
    };
    (least >= floor).then_some(least)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The shipped cell and its calibration (the marker probe's tests use
    /// it too).
    pub(crate) fn shipped() -> (CellConfig, TableMap) {
        let cfg = CellConfig::default_cell().unwrap();
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let map = TableMap::from_config(&cfg, root).unwrap();
        (cfg, map)
    }

    #[test]
    fn the_shipped_cell_has_a_marker_calibration_pose() {
        let (cfg, map) = shipped();
        let plan = marker_plan(&cfg, &map, &cfg.motors).unwrap();
        let arm = ArmModel::from_config(&cfg);
        // each joint moves the ball visibly at its pose, which is in view
        for i in 0..4 {
            let pose = &plan.poses[i];
            let s = px_per_unit(&arm, &map, &cfg.marker, pose, i);
            assert!(s >= MIN_PX_PER_DEG, "joint {i}: {s} px/deg");
            assert!(usable(&arm, &map, &cfg.marker, pose));
            let m = arm.marker_table(pose, cfg.marker.offset_cm);
            let px = map.project(m).unwrap();
            let r = map.camera.fx * cfg.marker.radius_cm / map.distance_cm(m);
            eprintln!(
                "joint {i}: pose {:?}, {s:.2} px/deg, ball at {px:.0?} r {r:.0} px",
                pose.to_deg_array()
            );
        }
        // the shipped cell has a finger marker: the gripper has a pose where
        // the finger ball is seen and moves with the opening
        let f = cfg
            .marker
            .finger
            .expect("the shipped cell has a finger marker");
        let pose = &plan.poses[4];
        let s = px_per_unit(&arm, &map, &cfg.marker, pose, 4);
        assert!(s >= MIN_PX_PER_CM, "gripper: {s} px/cm");
        assert_eq!(finger_unusable(&arm, &map, &f, pose), None);
        assert!(usable(&arm, &map, &cfg.marker, pose));
        eprintln!("gripper: pose {:?}, {s:.2} px/cm", pose.to_deg_array());
        // without one, the gripper is not measured and waits at the base's
        let mut bare = cfg.clone();
        bare.marker.finger = None;
        let plan = marker_plan(&bare, &map, &bare.motors).unwrap();
        assert_eq!(plan.poses[4], plan.poses[0]);
    }

    #[test]
    fn hidden_or_low_poses_are_not_usable() {
        let (cfg, map) = shipped();
        let arm = ArmModel::from_config(&cfg);
        // the fingers on the table
        let low = Joints::from_deg(0.0, 0.0, 0.0, -90.0, 2.0);
        assert!(!usable(&arm, &map, &cfg.marker, &low));
        // gripper pointing up: the ball is under the hand, hidden from the camera
        let up = Joints::from_deg(0.0, 60.0, -60.0, 20.0, 2.0);
        let m = arm.marker_table(&up, cfg.marker.offset_cm);
        assert!(m[2] > CLEAR_CM);
        assert!(!usable(&arm, &map, &cfg.marker, &up));
        // a camera that cannot see the arm at all: no pose
        let mut far = cfg.clone();
        far.marker.offset_cm = 2.0;
        far.table.base_x_cm = 500.0;
        assert!(matches!(
            marker_plan(&far, &map, &cfg.motors),
            Err(MeasureError::NoPose(_))
        ));
    }
}
