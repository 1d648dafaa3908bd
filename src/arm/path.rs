//! Paths that keep the fingertips off the table and above the parts.
//!
//! The motors are on/off: in a concurrent move every joint runs at its own
//! rate and stops when its time is up, so the tip does not follow a straight
//! line between two poses; a long move from home down to an approach can
//! sweep the fingers through the table (the real arm's clutch then slips and
//! the dead-reckoned pose is lost without a sign). Before a move runs, its
//! tip path is simulated with the motor model; where it dips below the
//! clearance, the move is split at the joint-space midpoint of its ends and
//! each half is checked again: shorter legs stay closer to the straight line
//! in joint space, whose poses lie between the two ends. (Cartesian
//! midpoints were tried first: near full reach they pass through poses that
//! dip more.) A move down to the table, or up from it, may bring the tip to
//! the table only near that end ([`NEAR_END_CM`]): one motor at a time, the
//! shoulder and elbow put the fingers on the table beside the part before
//! the wrist runs, and the wrist then stalls there.

use super::motion::{JointState, JointTracker, MotionError, MotorCommand, MotorModel, PlanMode};
use super::{ArmModel, Joints, MOTORS};

/// Halvings of one move at most (so at most `2^MAX_SPLITS` legs).
pub const MAX_SPLITS: u32 = 4;

/// Samples of the tip path per MOVE.
const SAMPLES: usize = 16;

/// A tip path must stay above the lower of its two ends (capped at
/// `TRANSIT_CM`, the height at which the fingers pass over the parts) less
/// `MARGIN_CM`.
pub const TRANSIT_CM: f64 = 3.0;
const MARGIN_CM: f64 = 0.2;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    #[error(transparent)]
    Motion(#[from] MotionError),
    #[error(
        "the tip would dip to {lowest_cm:.2} cm above the table, below the {clearance_cm:.2} cm clearance (or touch the table away from the part), even split into {legs} legs"
    )]
    Dips {
        lowest_cm: f64,
        clearance_cm: f64,
        legs: usize,
    },
}

/// The clearance a move between tip heights `z_from` and `z_to` must keep (cm).
/// Never deeper into the table than a grasp may press
/// ([`super::kinematics::MAX_PRESS_CM`]) plus the margin, whatever the ends say.
pub fn clearance_cm(z_from: f64, z_to: f64) -> f64 {
    (z_from.min(z_to).min(TRANSIT_CM) - MARGIN_CM).max(FLOOR_CM)
}

/// The lowest any move may take the tip (cm above the table): as deep as a
/// grasp may press ([`super::kinematics::MAX_PRESS_CM`]) and the margin.
/// The motion gate refuses any MOVE whose tip path goes below it.
pub const FLOOR_CM: f64 = -super::kinematics::MAX_PRESS_CM - MARGIN_CM;

/// The tip's path (table frame, cm) from `from` to `to` as the motor model
/// runs it, sampled [`SAMPLES`] times per MOVE, and the state it ends in.
fn tip_path(
    arm: &ArmModel,
    motors: &MotorModel,
    from: &JointState,
    to: &Joints,
    mode: PlanMode,
) -> Result<(Vec<nalgebra::Vector3<f64>>, JointState), MotionError> {
    let plan = motors.plan(from, to, mode)?;
    let tracker = JointTracker::new(motors.clone());
    let mut path = vec![arm.tip_table(&from.joints)];
    let mut cur = *from;
    for m in &plan.moves {
        path.extend(
            move_samples(&tracker, &cur, m)
                .iter()
                .map(|s| arm.tip_table(&s.joints)),
        );
        cur = tracker.apply(&cur, m);
    }
    Ok((path, plan.expected))
}

/// The states one MOVE passes through as `tracker` runs it from `from`,
/// [`SAMPLES`] of them evenly over its longest motor's time (the last is
/// where it ends): every motor runs from the start of the MOVE and stops
/// when its own time is up.
pub fn move_samples(
    tracker: &JointTracker,
    from: &JointState,
    m: &MotorCommand,
) -> Vec<JointState> {
    let longest = m.iter().map(|v| v.unsigned_abs()).max().unwrap_or(0);
    (1..=SAMPLES)
        .map(|k| {
            let t = (longest as f64 * k as f64 / SAMPLES as f64).round() as u32;
            let mut part = [0i32; MOTORS];
            for i in 0..MOTORS {
                part[i] = m[i].signum() * m[i].unsigned_abs().min(t) as i32;
            }
            tracker.apply(from, &part)
        })
        .collect()
}

/// The lowest tip height (cm, table frame) on the way from `from` to `to`
/// as the motor model runs it, and the state it ends in.
pub fn lowest_tip_cm(
    arm: &ArmModel,
    motors: &MotorModel,
    from: &JointState,
    to: &Joints,
    mode: PlanMode,
) -> Result<(f64, JointState), MotionError> {
    let (path, end) = tip_path(arm, motors, from, to, mode)?;
    let lowest = path.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
    Ok((lowest, end))
}

/// A move down to the table (or up from it) may bring the tip to the
/// table only within this distance (cm, across the table) of the end that
/// is there; elsewhere it keeps [`TOUCH_CM`] above the table. Otherwise a
/// joint that runs before the others (one motor at a time, or a slow one)
/// puts the fingers on the table beside the part, the next joint stalls
/// there silently, and the pose is lost.
pub const NEAR_END_CM: f64 = 1.0;

/// How high above the table the tip stays away from the ends (cm).
pub const TOUCH_CM: f64 = 0.3;

/// How far (cm) the sampled path comes below what it must keep: the
/// clearance near either end, and at least [`TOUCH_CM`] elsewhere; the
/// lowest point; and the end state.
fn shortfall(
    arm: &ArmModel,
    motors: &MotorModel,
    from: &JointState,
    to: &Joints,
    mode: PlanMode,
    clearance: f64,
) -> Result<(f64, f64, JointState), MotionError> {
    let (path, end) = tip_path(arm, motors, from, to, mode)?;
    let ends = [arm.tip_table(&from.joints), arm.tip_table(to)];
    let mut worst = f64::NEG_INFINITY;
    let mut lowest = f64::INFINITY;
    for p in &path {
        let near = ends
            .iter()
            .any(|e| (p.x - e.x).hypot(p.y - e.y) <= NEAR_END_CM);
        let floor = if near {
            clearance
        } else {
            clearance.max(TOUCH_CM)
        };
        worst = worst.max(floor - p.z);
        lowest = lowest.min(p.z);
    }
    Ok((worst, lowest, end))
}

/// The legs (targets, in order) that take the arm from `from` to `to`
/// with the tip above the clearance all the way; `[to]` when the direct
/// move is clear.
pub fn legs(
    arm: &ArmModel,
    motors: &MotorModel,
    from: &JointState,
    to: &Joints,
    mode: PlanMode,
) -> Result<Vec<Joints>, PathError> {
    let clearance = clearance_cm(arm.tip_table(&from.joints).z, arm.tip_table(to).z);
    let mut out = Vec::new();
    split(arm, motors, from, to, mode, clearance, MAX_SPLITS, &mut out)?;
    Ok(out)
}

/// The legs of a path from `from` to `to` that first raises the shoulder
/// alone by 15, 30 or 45 deg (up to `shoulder_max_rad`), each part checked
/// as [`legs`] checks it: for a low pose whose direct path would touch the
/// table (raising the shoulder lifts a forward-reaching arm). The direct
/// path's error when none is clear.
pub fn legs_lifting_first(
    arm: &ArmModel,
    motors: &MotorModel,
    from: &JointState,
    to: &Joints,
    mode: PlanMode,
    shoulder_max_rad: f64,
) -> Result<Vec<Joints>, PathError> {
    let direct = match legs(arm, motors, from, to, mode) {
        Ok(l) => return Ok(l),
        Err(e) => e,
    };
    let lifted = |deg: f64| -> Option<Vec<Joints>> {
        let shoulder_rad = (from.joints.shoulder_rad + deg.to_radians()).min(shoulder_max_rad);
        if shoulder_rad <= from.joints.shoulder_rad {
            return None;
        }
        let lift = Joints {
            shoulder_rad,
            ..from.joints
        };
        let mut out = legs(arm, motors, from, &lift, mode).ok()?;
        let up = motors.plan(from, &lift, mode).ok()?.expected;
        out.extend(legs(arm, motors, &up, to, mode).ok()?);
        Some(out)
    };
    [15.0, 30.0, 45.0]
        .into_iter()
        .find_map(lifted)
        .ok_or(direct)
}

#[allow(clippy::too_many_arguments)]
fn split(
    arm: &ArmModel,
    motors: &MotorModel,
    from: &JointState,
    to: &Joints,
    mode: PlanMode,
    clearance: f64,
    depth: u32,
    out: &mut Vec<Joints>,
) -> Result<JointState, PathError> {
    let (short, lowest, end) = shortfall(arm, motors, from, to, mode, clearance)?;
    if short <= 0.0 {
        out.push(*to);
        return Ok(end);
    }
    if depth == 0 {
        return Err(PathError::Dips {
            lowest_cm: lowest,
            clearance_cm: clearance,
            legs: 1usize << MAX_SPLITS,
        });
    }
    let (a, b) = (from.joints.to_array(), to.to_array());
    let mut m = [0.0; MOTORS];
    for k in 0..MOTORS {
        m[k] = (a[k] + b[k]) / 2.0;
    }
    let via = Joints::from_array(m);
    let half = split(arm, motors, from, &via, mode, clearance, depth - 1, out)?;
    split(arm, motors, &half, to, mode, clearance, depth - 1, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::grasp::{GraspPlanner, ObjectPose};
    use crate::config::CellConfig;

    fn setup() -> (CellConfig, ArmModel, MotorModel, GraspPlanner) {
        let cfg = CellConfig::default_cell().expect("default config");
        let arm = ArmModel::from_config(&cfg);
        let motors = MotorModel::new(cfg.motors, cfg.limits);
        let planner = GraspPlanner::from_config(&cfg);
        (cfg, arm, motors, planner)
    }

    fn approach(cfg: &CellConfig, planner: &GraspPlanner, x: f64, y: f64) -> Joints {
        let radial = (y - cfg.table.base_y_cm).atan2(x - cfg.table.base_x_cm);
        planner
            .plan_pick(
                &cfg.classes[4],
                &ObjectPose {
                    x_cm: x,
                    y_cm: y,
                    angle_rad: radial,
                },
            )
            .expect("pickable")
            .approach
    }

    /// Regression (issue 16 item 7): from a grasp pose at (13, 18) cm the
    /// direct path home sweeps the fingers over the table; raising the
    /// shoulder first gives a clear one.
    #[test]
    fn a_low_pose_goes_home_by_raising_the_shoulder_first() {
        let (cfg, arm, motors, planner) = setup();
        let (x, y) = (13.0, 18.0);
        let radial = (y - cfg.table.base_y_cm).atan2(x - cfg.table.base_x_cm);
        let at = planner
            .plan_pick(
                &cfg.classes[0],
                &ObjectPose {
                    x_cm: x,
                    y_cm: y,
                    angle_rad: radial,
                },
            )
            .expect("pickable")
            .at;
        let from = JointState::at(at);
        let mode = PlanMode::Concurrent;
        assert!(legs(&arm, &motors, &from, &cfg.home, mode).is_err());
        let max = cfg.limits.rotary_rad[1].max;
        let l = legs_lifting_first(&arm, &motors, &from, &cfg.home, mode, max).expect("a path");
        let first = l[0].to_array();
        let start = at.to_array();
        assert!(first[1] > start[1] + 0.2, "the shoulder rises first");
        for k in [0, 2, 3, 4] {
            assert_eq!(first[k], start[k], "joint {k} waits");
        }
        assert_eq!(l.last(), Some(&cfg.home));
        // a pose whose direct path is clear keeps it
        let approach = approach(&cfg, &planner, x, y);
        let direct = legs(&arm, &motors, &JointState::at(approach), &cfg.home, mode).unwrap();
        let same = legs_lifting_first(
            &arm,
            &motors,
            &JointState::at(approach),
            &cfg.home,
            mode,
            max,
        );
        assert_eq!(same.unwrap(), direct);
    }

    #[test]
    fn clearance_is_the_lower_end_capped_at_the_transit_height() {
        assert!((clearance_cm(11.0, 5.3) - (TRANSIT_CM - MARGIN_CM)).abs() < 1e-12);
        assert!((clearance_cm(5.3, 0.2) - (0.2 - MARGIN_CM)).abs() < 1e-12);
        assert!((clearance_cm(0.0, 6.0) + MARGIN_CM).abs() < 1e-12);
        let floor = -crate::arm::kinematics::MAX_PRESS_CM - MARGIN_CM;
        assert!((clearance_cm(-3.0, 6.0) - floor).abs() < 1e-12);
        assert_eq!(FLOOR_CM, floor);
    }

    #[test]
    fn a_far_approach_from_home_is_split_and_every_leg_keeps_the_clearance() {
        let (cfg, arm, motors, planner) = setup();
        let to = approach(&cfg, &planner, 12.6, 16.7);
        let from = JointState::at(cfg.home);
        // straight from home the fingers would sweep through the table
        let (direct, _) = lowest_tip_cm(&arm, &motors, &from, &to, PlanMode::Concurrent).unwrap();
        assert!(direct < 0.0, "direct path lowest {direct}");
        let l = legs(&arm, &motors, &from, &to, PlanMode::Concurrent).expect("a safe path");
        assert!(
            l.len() > 1 && l.len() <= 1 << MAX_SPLITS,
            "{} legs",
            l.len()
        );
        assert_eq!(l.last(), Some(&to));
        let clearance = clearance_cm(arm.tip_table(&cfg.home).z, arm.tip_table(&to).z);
        let mut cur = from;
        for leg in &l {
            let (low, end) = lowest_tip_cm(&arm, &motors, &cur, leg, PlanMode::Concurrent).unwrap();
            assert!(low >= clearance, "leg dips to {low}, clearance {clearance}");
            cur = end;
        }
    }

    #[test]
    fn one_motor_at_a_time_the_descent_is_split_so_the_fingers_meet_the_table_only_at_the_part() {
        let (cfg, arm, motors, planner) = setup();
        let (x, y) = (18.9, 9.1);
        let radial = (y - cfg.table.base_y_cm).atan2(x - cfg.table.base_x_cm);
        let plan = planner
            .plan_pick(
                &cfg.classes[4],
                &ObjectPose {
                    x_cm: x,
                    y_cm: y,
                    angle_rad: radial,
                },
            )
            .expect("pickable");
        let from = JointState::at(plan.approach);
        let seq = PlanMode::Sequential;
        let clearance = clearance_cm(arm.tip_table(&plan.approach).z, arm.tip_table(&plan.at).z);
        // shoulder and elbow first, wrist last: the fingers reach the table
        // beside the part, where the wrist would then stall
        let (short, lowest, _) = shortfall(&arm, &motors, &from, &plan.at, seq, clearance).unwrap();
        assert!(short > 0.0, "direct: lowest {lowest}, shortfall {short}");
        let l = legs(&arm, &motors, &from, &plan.at, seq).expect("a safe path");
        assert!(l.len() > 1, "{} legs", l.len());
        assert_eq!(l.last(), Some(&plan.at));
        let mut cur = from;
        for leg in &l {
            let (short, _, end) = shortfall(&arm, &motors, &cur, leg, seq, clearance).unwrap();
            assert!(short <= 0.0, "leg short by {short} cm");
            cur = end;
        }
        // all at once, the same descent needs no split
        let both = legs(&arm, &motors, &from, &plan.at, PlanMode::Concurrent).unwrap();
        assert_eq!(both, vec![plan.at]);
    }

    #[test]
    fn a_clear_move_is_one_leg() {
        let (cfg, arm, motors, planner) = setup();
        let to = approach(&cfg, &planner, 18.9, 9.1);
        let from = JointState::at(cfg.home);
        let l = legs(&arm, &motors, &from, &to, PlanMode::Concurrent).unwrap();
        assert_eq!(l, vec![to]);
    }

    #[test]
    fn a_target_under_the_table_has_no_safe_path() {
        let (cfg, arm, motors, _) = setup();
        // the gripper straight down with the shoulder lowered: tip far below the surface
        let mut to = cfg.home;
        to.shoulder_rad = 10f64.to_radians();
        to.wrist_rad = -60f64.to_radians();
        assert!(arm.tip_table(&to).z < -1.0);
        let from = JointState::at(cfg.home);
        let r = legs(&arm, &motors, &from, &to, PlanMode::Concurrent);
        assert!(matches!(r, Err(PathError::Dips { .. })), "{r:?}");
    }

    #[test]
    fn a_target_out_of_limits_is_a_motion_error() {
        let (cfg, arm, motors, _) = setup();
        let mut to = cfg.home;
        to.wrist_rad = 170f64.to_radians();
        let r = legs(
            &arm,
            &motors,
            &JointState::at(cfg.home),
            &to,
            PlanMode::Concurrent,
        );
        assert!(matches!(r, Err(PathError::Motion(_))), "{r:?}");
    }
}
