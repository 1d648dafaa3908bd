//! The digital twin is not an echo: its true parameters differ from the
//! nominal config (within the bounds), motor time turns into motion
//! with lag, backlash, sag and stalls, and it grasps, carries and releases
//! objects only when the fingers really straddle them.

#![cfg(feature = "sim")]

use nalgebra::Point3;
use pickcell::arm::{ArmModel, Joints};
use pickcell::config::CellConfig;
use pickcell::sim::arm::SimArm;
use pickcell::sim::world::{World, WorldObject};

fn cfg() -> CellConfig {
    CellConfig::default_cell().unwrap()
}

fn run(arm: &mut SimArm, world: &mut World, motor: usize, ms: i32) {
    arm.begin_move();
    arm.drive(
        world,
        motor,
        ms.signum() as i8,
        0.0,
        f64::from(ms.unsigned_abs()),
    );
}

#[test]
fn true_parameters_are_drawn_around_the_nominal_config() {
    let c = cfg();
    let a = SimArm::new(&c, 1);
    let b = SimArm::new(&c, 1);
    let other = SimArm::new(&c, 2);
    assert_eq!(a.params(), b.params(), "same seed, same twin");
    assert_ne!(a.params(), other.params());
    for seed in 0..50 {
        let p = SimArm::new(&c, seed).params().clone();
        for i in 0..5 {
            let r = &c.motors.rates[i];
            let up = p.rate[i][0] / r.up_per_s;
            let down = p.rate[i][1] / r.down_per_s;
            assert!((0.9..=1.1).contains(&up), "seed {seed} motor {i} up x{up}");
            assert!(
                (0.9..=1.1).contains(&down),
                "seed {seed} motor {i} down x{down}"
            );
            assert!(
                p.lag_ms[i] > 0.7 * c.motors.start_lag_ms
                    && p.lag_ms[i] < 1.3 * c.motors.start_lag_ms
            );
        }
        // the rates are not the nominal ones
        assert!((p.rate[0][0] - c.motors.rates[0].up_per_s).abs() > 1e-9);
        assert!(p.sag_max > 0.05 && p.sag_max < 0.2);
    }
}

#[test]
fn a_motor_moves_for_its_time_minus_the_lag_at_its_true_rate() {
    let c = cfg();
    let mut arm = SimArm::new(&c, 3);
    let mut w = World::default();
    let p = arm.params().clone();
    let start = arm.true_joints().base_rad;
    run(&mut arm, &mut w, 0, 2000);
    let moved = arm.true_joints().base_rad - start;
    let expect = p.rate[0][0] * (2000.0 - p.lag_ms[0]) / 1000.0;
    let rel = moved / expect;
    assert!(
        (0.93..1.07).contains(&rel),
        "moved {moved} rad, expected about {expect}"
    );
    // shorter than the lag: nothing moves
    let before = arm.true_joints();
    run(&mut arm, &mut w, 1, 40);
    assert_eq!(arm.true_joints(), before);
}

#[test]
fn direction_changes_lose_the_backlash() {
    let c = cfg();
    let mut arm = SimArm::new(&c, 4);
    let mut w = World::default();
    let p = arm.params().clone();
    let start = arm.true_joints().elbow_rad;
    run(&mut arm, &mut w, 2, 1500);
    let up = arm.true_joints().elbow_rad - start;
    // down for the time that covers the same angle at the down rate
    let ms = (up / p.rate[2][1] * 1000.0 + p.lag_ms[2]).round() as i32;
    run(&mut arm, &mut w, 2, -ms);
    let back = arm.true_joints().elbow_rad - start;
    // it does not return: short by about the backlash
    assert!(
        back > 0.4 * p.backlash[2],
        "short by {back} rad, backlash {}",
        p.backlash[2]
    );
    assert!(
        back < 1.8 * p.backlash[2] + 0.01,
        "short by {back} rad, backlash {}",
        p.backlash[2]
    );
}

#[test]
fn a_joint_stalls_silently_at_its_true_stop() {
    let c = cfg();
    let mut arm = SimArm::new(&c, 5);
    let mut w = World::default();
    let stop = arm.params().stops[3];
    for _ in 0..5 {
        run(&mut arm, &mut w, 3, 10_000);
    }
    let wrist = arm.true_joints().wrist_rad;
    assert_eq!(wrist, stop.max);
    assert!(
        wrist > c.limits.rotary_rad[3].max,
        "the true stop lies beyond the soft limit"
    );
}

#[test]
fn the_battery_sags_with_motor_time() {
    let c = cfg();
    let mut arm = SimArm::new(&c, 6);
    let mut w = World::default();
    let fresh = arm.battery_factor();
    for k in 0..200 {
        run(&mut arm, &mut w, 3, if k % 2 == 0 { 9000 } else { -9000 });
    }
    assert!(arm.on_time_s() > 1700.0);
    let tired = arm.battery_factor();
    assert_eq!(fresh, 1.0);
    assert!(tired < 0.95 && tired > 0.8, "battery factor {tired}");
}

/// Put the arm with its tip at a table point, pointing down, gripper open.
fn arm_at(c: &CellConfig, seed: u64, x: f64, y: f64, z: f64, open_cm: f64) -> SimArm {
    let model = ArmModel::from_config(c);
    let ik = model
        .ik_table(Point3::new(x, y, z), -std::f64::consts::FRAC_PI_2)
        .unwrap();
    let mut arm = SimArm::new(c, seed);
    arm.set_joints(Joints {
        gripper_cm: open_cm,
        ..ik.joints
    });
    arm
}

fn object_at(c: &CellConfig, class: usize, x: f64, y: f64, angle: f64) -> World {
    let _ = c;
    World {
        objects: vec![WorldObject {
            class,
            x_cm: x,
            y_cm: y,
            z_cm: 0.0,
            angle_rad: angle,
            held: false,
        }],
    }
}

#[test]
fn grasp_carry_and_release() {
    let c = cfg();
    let model = ArmModel::from_config(&c);
    let (x, y) = (15.0, 10.0);
    let radial = model.radial_dir_table(x, y);
    let class = 0; // aluminium, 1.6 cm wide
    let h = c.classes[class].height_cm;
    let mut w = object_at(&c, class, x + 0.3, y, radial);
    let mut arm = arm_at(&c, 7, x, y, h / 2.0, 2.4);
    // close the gripper: the fingers stall on the part
    run(&mut arm, &mut w, 4, -2000);
    let held = arm.held().expect("the part is grasped");
    assert!(w.objects[0].held);
    assert!((arm.true_joints().gripper_cm - held.width_cm).abs() < 1e-9);
    assert!((held.width_cm - 1.6).abs() < 0.05);
    // lift (shoulder up) and turn the base: the part comes along
    run(&mut arm, &mut w, 1, 1500);
    assert!(w.objects[0].z_cm > 0.5, "lifted to {}", w.objects[0].z_cm);
    run(&mut arm, &mut w, 0, 3000);
    let moved = (w.objects[0].x_cm - x).hypot(w.objects[0].y_cm - y);
    assert!(moved > 3.0, "carried {moved} cm");
    // open: released, falls on the table where it is
    let (rx, ry) = (w.objects[0].x_cm, w.objects[0].y_cm);
    run(&mut arm, &mut w, 4, 800);
    assert!(arm.held().is_none());
    assert!(!w.objects[0].held);
    assert_eq!(w.objects[0].z_cm, 0.0);
    assert_eq!((w.objects[0].x_cm, w.objects[0].y_cm), (rx, ry));
}

#[test]
fn no_grasp_across_the_long_axis_or_beside_the_part() {
    let c = cfg();
    let model = ArmModel::from_config(&c);
    let (x, y) = (15.0, 10.0);
    let radial = model.radial_dir_table(x, y);
    let h = c.classes[0].height_cm;
    // long axis across the fingers: 4 cm does not fit a 2.4 cm opening
    let mut w = object_at(&c, 0, x, y, radial + std::f64::consts::FRAC_PI_2);
    let mut arm = arm_at(&c, 8, x, y, h / 2.0, 2.4);
    run(&mut arm, &mut w, 4, -2000);
    assert!(arm.held().is_none());
    assert!(arm.true_joints().gripper_cm < 0.5, "closed on nothing");
    // aligned but 2 cm to the side
    let side = radial + std::f64::consts::FRAC_PI_2;
    let mut w = object_at(&c, 0, x + 2.0 * side.cos(), y + 2.0 * side.sin(), radial);
    let mut arm = arm_at(&c, 8, x, y, h / 2.0, 2.4);
    run(&mut arm, &mut w, 4, -2000);
    assert!(arm.held().is_none());
    // aligned, centred, but the tip 3 cm above the part
    let mut w = object_at(&c, 0, x, y, radial);
    let mut arm = arm_at(&c, 8, x, y, h + 3.0, 2.4);
    run(&mut arm, &mut w, 4, -2000);
    assert!(arm.held().is_none());
}
