//! The motor timing model: signs, lag, backlash, long moves, plan modes, and
//! dead reckoning from reported ms.

use pickcell::arm::Joints;
use pickcell::arm::motion::{JointState, JointTracker, MotionError, MotorModel, PlanMode};
use pickcell::config::CellConfig;

fn model() -> (CellConfig, MotorModel) {
    let cfg = CellConfig::default_cell().unwrap();
    let m = MotorModel::new(cfg.motors, cfg.limits);
    (cfg, m)
}

fn deg(v: f64) -> f64 {
    v.to_radians()
}

#[test]
fn each_direction_has_its_sign_and_rate() {
    let (cfg, m) = model();
    let home = JointState::at(cfg.home);
    // shoulder up 10 deg at 10 deg/s: 1000 ms + 150 lag, sign +
    let up = Joints {
        shoulder_rad: cfg.home.shoulder_rad + deg(10.0),
        ..cfg.home
    };
    let p = m.plan(&home, &up, PlanMode::Concurrent).unwrap();
    assert_eq!(p.moves, vec![[0, 1150, 0, 0, 0]]);
    // shoulder down 10 deg at 20 deg/s: 500 ms + 150 lag, sign -
    let down = Joints {
        shoulder_rad: cfg.home.shoulder_rad - deg(10.0),
        ..cfg.home
    };
    let p = m.plan(&home, &down, PlanMode::Concurrent).unwrap();
    assert_eq!(p.moves, vec![[0, -650, 0, 0, 0]]);
    // base counter-clockwise is +; gripper opening 1.5 cm at 1.5 cm/s is +1150
    let t = Joints {
        base_rad: cfg.home.base_rad + deg(12.0),
        gripper_cm: cfg.home.gripper_cm + 1.5,
        ..cfg.home
    };
    let p = m.plan(&home, &t, PlanMode::Concurrent).unwrap();
    assert_eq!(p.moves, vec![[1150, 0, 0, 0, 1150]]);
}

#[test]
fn backlash_is_added_on_reversal_only() {
    let (cfg, m) = model();
    let tgt = Joints {
        wrist_rad: cfg.home.wrist_rad + deg(5.0),
        ..cfg.home
    };
    // wrist 25 deg/s both ways, backlash 3 deg = 120 ms
    let mut s = JointState::at(cfg.home);
    s.last_dir[3] = 1; // last ran up: no reversal
    assert_eq!(
        m.plan(&s, &tgt, PlanMode::Concurrent).unwrap().moves,
        vec![[0, 0, 0, 350, 0]]
    );
    s.last_dir[3] = -1; // last ran down: reversal
    assert_eq!(
        m.plan(&s, &tgt, PlanMode::Concurrent).unwrap().moves,
        vec![[0, 0, 0, 470, 0]]
    );
    s.last_dir[3] = 0; // unknown: assumed taken up
    assert_eq!(
        m.plan(&s, &tgt, PlanMode::Concurrent).unwrap().moves,
        vec![[0, 0, 0, 350, 0]]
    );
}

#[test]
fn tracker_lands_on_the_planned_target() {
    let (cfg, m) = model();
    let tracker = JointTracker::new(m.clone());
    let mut s = JointState::at(cfg.home);
    s.last_dir = [1, -1, 1, -1, 1];
    // every joint moves the way it last ran (no backlash): base +, shoulder
    // -, elbow +, wrist -, gripper + from home
    let h = cfg.home.to_deg_array();
    let tgt = Joints::from_deg(h[0] + 25.0, 60.0, -70.0, -50.0, 3.0);
    let p = m.plan(&s, &tgt, PlanMode::Concurrent).unwrap();
    let mut t = s;
    for mv in &p.moves {
        t = tracker.apply(&t, mv);
    }
    let a = t.joints.to_array();
    let b = tgt.to_array();
    for i in 0..5 {
        // whole-ms rounding: at most half a ms of the fastest rate
        // (25 deg/s for the joints, 1.5 cm/s for the gripper)
        let tol = if i < 4 { deg(0.02) } else { 0.001 };
        assert!((a[i] - b[i]).abs() < tol, "motor {i}: {} vs {}", a[i], b[i]);
    }
    // directions recorded
    assert_eq!(t.last_dir, [1, -1, 1, -1, 1]);
}

#[test]
fn tracker_ignores_runs_shorter_than_the_lag() {
    let (cfg, m) = model();
    let tracker = JointTracker::new(m);
    let s = JointState::at(cfg.home);
    let t = tracker.apply(&s, &[100, -149, 0, 0, 0]);
    assert_eq!(t.joints, cfg.home);
}

#[test]
fn tracker_clamps_at_joint_limits() {
    let (cfg, m) = model();
    let tracker = JointTracker::new(m);
    let s = JointState::at(cfg.home);
    // 10 s of base CCW at 12 deg/s would be 118 deg past home; limit 120
    let t = tracker.apply(&s, &[10_000, 0, 0, 0, 0]);
    let t = tracker.apply(&t, &[10_000, 0, 0, 0, 0]);
    assert!((t.joints.base_rad - deg(120.0)).abs() < 1e-12);
}

#[test]
fn long_moves_are_split_each_paying_the_lag() {
    let (cfg, m) = model();
    let s = JointState::at(Joints {
        base_rad: deg(-110.0),
        ..cfg.home
    });
    let tgt = Joints {
        base_rad: deg(110.0),
        ..cfg.home
    };
    // 220 deg at 12 deg/s = 18333 ms of travel: two moves of 9167 + 150
    let p = m.plan(&s, &tgt, PlanMode::Concurrent).unwrap();
    assert_eq!(p.moves.len(), 2);
    for mv in &p.moves {
        assert!(mv[0] <= cfg.motors.max_move_ms as i32);
        assert!(mv[0] > 9000);
    }
    let travel: i32 = p.moves.iter().map(|mv| mv[0] - 150).sum();
    assert!((travel - 18333).abs() <= 1, "{travel}");
    assert!((p.expected.joints.base_rad - deg(110.0)).abs() < deg(0.05));
}

#[test]
fn long_moves_are_refused_when_splitting_is_off() {
    let (mut cfg, _) = model();
    cfg.motors.split_long_moves = false;
    let m = MotorModel::new(cfg.motors, cfg.limits);
    let s = JointState::at(Joints {
        base_rad: deg(-110.0),
        ..cfg.home
    });
    let tgt = Joints {
        base_rad: deg(110.0),
        ..cfg.home
    };
    match m.plan(&s, &tgt, PlanMode::Concurrent) {
        Err(MotionError::TooLong { motor, ms, max_ms }) => {
            assert_eq!(motor, "base");
            assert_eq!(max_ms, 10_000);
            assert!(ms > 18_000);
        }
        other => panic!("expected TooLong, got {other:?}"),
    }
}

#[test]
fn targets_outside_limits_are_refused_before_any_command() {
    let (cfg, m) = model();
    let s = JointState::at(cfg.home);
    let bad = Joints {
        elbow_rad: deg(150.0),
        ..cfg.home
    };
    match m.plan(&s, &bad, PlanMode::Concurrent) {
        Err(MotionError::OutOfLimits { motor, target, .. }) => {
            assert_eq!(motor, "elbow");
            assert!((target - 150.0).abs() < 1e-9);
        }
        other => panic!("expected OutOfLimits, got {other:?}"),
    }
    let nan = Joints {
        gripper_cm: f64::NAN,
        ..cfg.home
    };
    assert!(matches!(
        m.plan(&s, &nan, PlanMode::Concurrent),
        Err(MotionError::NotFinite { motor: "gripper" })
    ));
}

#[test]
fn sequential_moves_one_motor_at_a_time_and_takes_longer() {
    let (cfg, m) = model();
    let s = JointState::at(cfg.home);
    let tgt = Joints::from_deg(20.0, 70.0, -80.0, -60.0, 3.0);
    let c = m.plan(&s, &tgt, PlanMode::Concurrent).unwrap();
    let q = m.plan(&s, &tgt, PlanMode::Sequential).unwrap();
    assert_eq!(c.moves.len(), 1);
    assert_eq!(q.moves.len(), 5);
    for mv in &q.moves {
        assert_eq!(mv.iter().filter(|&&v| v != 0).count(), 1);
    }
    // the same per-motor time, just not overlapped
    let sum_c: i32 = c.moves[0].iter().map(|v| v.abs()).sum();
    let sum_q: i32 = q
        .moves
        .iter()
        .flat_map(|mv| mv.iter())
        .map(|v| v.abs())
        .sum();
    assert_eq!(sum_c, sum_q);
    assert!(q.duration_ms() > c.duration_ms());
    assert_eq!(c.expected, q.expected);
}

#[test]
fn no_change_plans_no_move() {
    let (cfg, m) = model();
    let p = m
        .plan(&JointState::at(cfg.home), &cfg.home, PlanMode::Concurrent)
        .unwrap();
    assert!(p.moves.is_empty());
    assert_eq!(p.duration_ms(), 0);
}

#[test]
fn the_least_time_is_the_slowest_motor_and_never_more_than_the_plan() {
    let (cfg, m) = model();
    let home = cfg.home;
    // shoulder up 10 deg (1150 ms with its lag) and the gripper 1.5 cm
    // (1150 ms) at once: 1150, not 2300
    let t = Joints {
        shoulder_rad: home.shoulder_rad + deg(10.0),
        gripper_cm: home.gripper_cm + 1.5,
        ..home
    };
    assert!((m.least_time_ms(&home, &t) - 1150.0).abs() < 1e-6);
    // base 24 deg at 12 deg/s dominates: 2150
    let t2 = Joints {
        base_rad: home.base_rad - deg(24.0),
        ..t
    };
    assert!((m.least_time_ms(&home, &t2) - 2150.0).abs() < 1e-6);
    assert_eq!(m.least_time_ms(&home, &home), 0.0);
    // a path: the legs' sum; back, the shoulder (650 ms down) waits for the
    // gripper (1150 ms closing)
    let out_and_back = m.least_path_ms(&[home, t, home]);
    assert!((out_and_back - 2300.0).abs() < 1e-6, "{out_and_back}");
    // never more than the plan's longest motor, move by move
    let plan = m
        .plan(&JointState::at(home), &t2, PlanMode::Concurrent)
        .unwrap();
    let planned: i32 = plan
        .moves
        .iter()
        .map(|mv| mv.iter().map(|v| v.abs()).max().unwrap())
        .sum();
    assert!(m.least_time_ms(&home, &t2) <= f64::from(planned) + 1.0);
}
