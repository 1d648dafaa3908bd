//! Kinematics and grasp planning of the OWI arm model against the default cell.

use std::f64::consts::PI;

use nalgebra::Point3;
use pickcell::arm::grasp::{GraspError, GraspPlanner, ObjectPose, axis_deviation};
use pickcell::arm::{ArmModel, IkError, Joints};
use pickcell::config::CellConfig;
use proptest::prelude::*;

fn cell() -> CellConfig {
    CellConfig::default_cell().expect("default cell is valid")
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// 0.01 mm
const TOL_CM: f64 = 0.001;

#[test]
fn fk_of_home_matches_hand_computation() {
    let cfg = cell();
    let m = ArmModel::from_config(&cfg);
    // shoulder 90: elbow straight above the shoulder; elbow -90: forearm
    // horizontal forward; wrist -30: gripper 30 deg below horizontal.
    let j = Joints::from_deg(0.0, 90.0, -90.0, -30.0, 0.0);
    let t = m.fk_base(&j);
    let r = 11.3 + 10.0 * (30f64.to_radians()).cos();
    let z = 7.0 + 9.0 - 10.0 * (30f64.to_radians()).sin();
    assert!(dist(t.tip_cm, [r, 0.0, z]) < 1e-9, "{:?}", t.tip_cm);
    assert!((t.pitch_rad.to_degrees() + 30.0).abs() < 1e-9);
    // base at table (15, -4) facing +y: arm +x is table +y
    let tt = m.fk_table(&j);
    assert!(
        dist(tt.tip_cm, [15.0, -4.0 + r, z]) < 1e-9,
        "{:?}",
        tt.tip_cm
    );
}

#[test]
fn table_and_base_frames_are_inverse() {
    let m = ArmModel::from_config(&cell());
    for &(x, y, z) in &[(0.0, 0.0, 0.0), (13.0, 10.0, 1.0), (-5.0, 30.0, 7.5)] {
        let p = Point3::new(x, y, z);
        let q = m.base_to_table(m.table_to_base(p));
        assert!((p - q).norm() < 1e-12);
    }
    // the point straight ahead of the base, 10 cm away
    let b = m.table_to_base(Point3::new(15.0, 6.0, 0.0));
    assert!((b.x - 10.0).abs() < 1e-12 && b.y.abs() < 1e-12);
}

#[test]
fn seed_target_is_reachable_straight_down() {
    let m = ArmModel::from_config(&cell());
    let s = m.ik_table(Point3::new(13.0, 10.0, 1.0), -PI / 2.0).unwrap();
    assert!(!s.relaxed);
    assert!(s.elbow_up);
    assert!((s.pitch_rad + PI / 2.0).abs() < 1e-12);
    assert!(dist(m.fk_table(&s.joints).tip_cm, [13.0, 10.0, 1.0]) < TOL_CM);
}

#[test]
fn dense_grid_round_trips_and_stays_within_limits() {
    let cfg = cell();
    let m = ArmModel::from_config(&cfg);
    let (mut solved, mut straight, mut total) = (0, 0, 0);
    for zi in [0.5, 1.0, 3.0, 6.0] {
        let mut x = cfg.workspace.x_cm.min;
        while x <= cfg.workspace.x_cm.max {
            let mut y = cfg.workspace.y_cm.min;
            while y <= cfg.workspace.y_cm.max {
                total += 1;
                if let Ok(s) = m.ik_table(Point3::new(x, y, zi), -PI / 2.0) {
                    solved += 1;
                    if !s.relaxed {
                        straight += 1;
                    }
                    m.check_limits(&s.joints).expect("solution within limits");
                    let t = m.fk_table(&s.joints);
                    assert!(
                        dist(t.tip_cm, [x, y, zi]) < TOL_CM,
                        "({x},{y},{zi}) -> {:?}",
                        t.tip_cm
                    );
                    assert!((t.pitch_rad - s.pitch_rad).abs() < 1e-9);
                    assert!((s.pitch_rad + PI / 2.0).abs() <= cfg.grasp.pitch_relax_rad + 1e-9);
                }
                y += 0.5;
            }
            x += 0.5;
        }
    }
    // The default cell is laid out so most of the workspace is pickable.
    assert!(solved * 10 >= total * 8, "solved {solved} of {total}");
    assert!(straight * 2 >= total, "straight down {straight} of {total}");
}

fn joint_strategy() -> impl Strategy<Value = Joints> {
    let cfg = cell();
    let l = cfg.limits.rotary_rad;
    (
        l[0].min..l[0].max,
        l[1].min..l[1].max,
        l[2].min..l[2].max,
        l[3].min..l[3].max,
    )
        .prop_map(|(b, s, e, w)| Joints {
            base_rad: b,
            shoulder_rad: s,
            elbow_rad: e,
            wrist_rad: w,
            gripper_cm: 0.0,
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, max_global_rejects: 200_000, ..ProptestConfig::default() })]
    /// Any pose the arm can take (tip in front of the base axis, links above
    /// the table, outside keep-out zones) is found again by IK: FK(IK(p)) = p.
    #[test]
    fn fk_ik_round_trip_random(j in joint_strategy()) {
        let cfg = cell();
        let m = ArmModel::from_config(&cfg);
        let chain = m.planar_chain(&j);
        prop_assume!(chain[3].0 > 0.5);
        prop_assume!(chain[1].1 >= 0.0 && chain[2].1 >= 0.0 && chain[3].1 >= 0.0);
        let t = m.fk_table(&j);
        let p = Point3::new(t.tip_cm[0], t.tip_cm[1], t.tip_cm[2]);
        prop_assume!(m.keepout_at(p).is_none());
        let s = m.ik_table(p, t.pitch_rad).expect("reachable pose must solve");
        m.check_limits(&s.joints).expect("within limits");
        let back = m.fk_table(&s.joints);
        prop_assert!(dist(back.tip_cm, t.tip_cm) < TOL_CM);
    }
}

#[test]
fn far_point_is_out_of_reach_with_distance() {
    let m = ArmModel::from_config(&cell());
    match m.ik_table(Point3::new(15.0, 40.0, 1.0), -PI / 2.0) {
        Err(IkError::OutOfReach {
            distance_cm,
            reach_cm,
            ..
        }) => {
            assert!((reach_cm - 20.3).abs() < 1e-9);
            assert!(distance_cm > reach_cm);
        }
        other => panic!("expected OutOfReach, got {other:?}"),
    }
}

#[test]
fn point_behind_the_base_hits_the_base_limit() {
    let m = ArmModel::from_config(&cell());
    // directly behind the base: base angle 180 deg, limit 120
    match m.ik_table(Point3::new(15.0, -14.0, 1.0), -PI / 2.0) {
        Err(IkError::JointLimit {
            joint, angle_deg, ..
        }) => {
            assert_eq!(joint, "base");
            assert!((angle_deg.abs() - 180.0).abs() < 1e-6);
        }
        other => panic!("expected base JointLimit, got {other:?}"),
    }
}

#[test]
fn wrist_limit_reported_when_in_reach_but_too_steep() {
    let mut cfg = cell();
    // a wrist that cannot bend down far enough for any pitch within relax range
    cfg.limits.rotary_rad[3].min = (-20f64).to_radians();
    cfg.grasp.pitch_relax_rad = 0.0;
    let m = ArmModel::from_config(&cfg);
    match m.ik_table(Point3::new(13.0, 10.0, 1.0), -PI / 2.0) {
        Err(IkError::JointLimit { joint, .. }) => assert_eq!(joint, "wrist"),
        other => panic!("expected wrist JointLimit, got {other:?}"),
    }
}

#[test]
fn keepout_zone_is_refused_by_name() {
    let m = ArmModel::from_config(&cell());
    match m.ik_table(Point3::new(28.0, 18.0, 1.0), -PI / 2.0) {
        Err(IkError::Keepout { zone }) => assert_eq!(zone, "camera-post"),
        other => panic!("expected Keepout, got {other:?}"),
    }
}

#[test]
fn below_table_and_non_finite_are_refused() {
    let m = ArmModel::from_config(&cell());
    assert!(matches!(
        m.ik_table(Point3::new(13.0, 10.0, -1.0), -PI / 2.0),
        Err(IkError::BelowTable { link: "tip", .. })
    ));
    assert_eq!(
        m.ik_table(Point3::new(f64::NAN, 10.0, 1.0), -PI / 2.0),
        Err(IkError::NotFinite)
    );
}

#[test]
fn relaxed_pitch_extends_reach() {
    let cfg = cell();
    let m = ArmModel::from_config(&cfg);
    // 22 cm straight ahead: beyond straight-down reach, within relaxed reach
    let p = Point3::new(15.0, 18.0, 1.0);
    let strict = ArmModel {
        pitch_relax_rad: 0.0,
        ..m.clone()
    };
    assert!(strict.ik_table(p, -PI / 2.0).is_err());
    let s = m.ik_table(p, -PI / 2.0).expect("relaxed solution");
    assert!(s.relaxed);
    assert!(s.pitch_rad > -PI / 2.0, "tilts forward to reach further");
    assert!(dist(m.fk_table(&s.joints).tip_cm, [15.0, 18.0, 1.0]) < TOL_CM);
}

#[test]
fn axis_deviation_folds_by_symmetry() {
    let d = |a: f64, r: f64, s: f64| {
        axis_deviation(a.to_radians(), r.to_radians(), s.to_radians()).to_degrees()
    };
    assert!((d(10.0, 0.0, 180.0) - 10.0).abs() < 1e-9);
    assert!((d(170.0, 0.0, 180.0) - 10.0).abs() < 1e-9);
    assert!((d(-100.0, 0.0, 180.0) - 80.0).abs() < 1e-9);
    assert!((d(80.0, 0.0, 90.0) - 10.0).abs() < 1e-9);
    // no symmetry still folds by 180: an axis is an axis
    assert!((d(190.0, 0.0, 360.0) - 10.0).abs() < 1e-9);
}

#[test]
fn grasp_feasible_only_near_radial() {
    let cfg = cell();
    let planner = GraspPlanner::from_config(&cfg);
    let class = &cfg.classes[0];
    let radial = planner.model.radial_dir_table(13.0, 10.0);
    let ok = planner
        .plan_pick(
            class,
            &ObjectPose {
                x_cm: 13.0,
                y_cm: 10.0,
                angle_rad: radial + 20f64.to_radians() + PI,
            },
        )
        .expect("20 deg off radial (and flipped) is within 25 deg tolerance");
    assert!((ok.deviation_rad.to_degrees() - 20.0).abs() < 1e-6);
    assert!(ok.approach.gripper_cm > class.grip_width_cm);
    assert!(ok.actuated.gripper_cm < class.grip_width_cm);
    // the approach is above the grasp
    let m = &planner.model;
    let za = m.fk_table(&ok.approach).tip_cm[2];
    let zg = m.fk_table(&ok.at).tip_cm[2];
    assert!((za - zg - cfg.grasp.approach_height_cm).abs() < TOL_CM);
    match planner.plan_pick(
        class,
        &ObjectPose {
            x_cm: 13.0,
            y_cm: 10.0,
            angle_rad: radial + 60f64.to_radians(),
        },
    ) {
        Err(GraspError::AngleInfeasible {
            deviation_deg,
            tolerance_deg,
        }) => {
            assert!((deviation_deg - 60.0).abs() < 1e-6);
            assert!((tolerance_deg - 25.0).abs() < 1e-9);
        }
        other => panic!("expected AngleInfeasible, got {other:?}"),
    }
}

#[test]
fn pick_outside_workspace_is_refused() {
    let cfg = cell();
    let planner = GraspPlanner::from_config(&cfg);
    let e = planner
        .plan_pick(
            &cfg.classes[0],
            &ObjectPose {
                x_cm: -3.0,
                y_cm: 10.0,
                angle_rad: 0.0,
            },
        )
        .unwrap_err();
    assert!(matches!(e, GraspError::OutsideWorkspace { .. }), "{e}");
}

#[test]
fn place_plan_opens_at_the_place_spot() {
    let cfg = cell();
    let planner = GraspPlanner::from_config(&cfg);
    let class = &cfg.classes[0];
    let p = planner.plan_place(class).unwrap();
    let t = planner.model.fk_table(&p.at).tip_cm;
    assert!(dist([t[0], t[1], 0.0], [cfg.place_cm[0], cfg.place_cm[1], 0.0]) < TOL_CM);
    assert!(p.actuated.gripper_cm > p.at.gripper_cm, "opens to release");
}
