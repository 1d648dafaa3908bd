//! The repeatability test and the motor calibration against the simulated
//! device in process, on a virtual clock, through the real ArmLink.

#![cfg(feature = "sim")]

use std::sync::{Arc, Mutex};

use pickcell::arm::ArmModel;
use pickcell::arm::motion::MotorModel;
use pickcell::cell::measure::{CalibrationPlan, RepeatSpec, calibrate_motors, repeatability};
use pickcell::config::CellConfig;
use pickcell::sim::arm::SimCell;
use pickcell::sim::device::SimDevice;

mod common;
use common::{Driver, driven_twin};

fn setup(seed: u64) -> (CellConfig, Arc<Mutex<SimDevice>>, Driver) {
    let (cfg, _cell, dev, drv) = rig(seed);
    (cfg, dev, drv)
}

/// [`setup`], and the twin's cell for a simulated camera.
fn rig(
    seed: u64,
) -> (
    CellConfig,
    Arc<Mutex<SimCell>>,
    Arc<Mutex<SimDevice>>,
    Driver,
) {
    let cfg = CellConfig::default_cell().unwrap();
    let (cell, dev, drv) = driven_twin(&cfg, seed);
    (cfg, cell, dev, drv)
}

const SPEC: RepeatSpec = RepeatSpec {
    target_cm: [13.0, 10.0],
    z_cm: 1.0,
    iterations: 12,
};

#[test]
fn repeatability_measures_real_open_loop_error() {
    let (cfg, _dev, mut drv) = setup(7);
    let motors = MotorModel::new(cfg.motors, cfg.limits);
    let mut seen = 0;
    let mut probe = drv.sim_probe();
    let r = repeatability(&cfg, &motors, &mut drv, &mut probe, SPEC, |_, _| seen += 1).unwrap();
    assert_eq!(r.errors_cm.len(), 12);
    assert_eq!(seen, 12);
    assert!(r.mean_error_cm <= r.max_error_cm);
    // the twin is not the nominal model: open loop misses, and drifts
    assert!(r.mean_error_cm > 0.05, "{r:?}");
    assert!(r.errors_cm.iter().all(|e| e.is_finite()));
}

#[test]
fn motor_calibration_recovers_the_twins_true_parameters() {
    let (cfg, dev, mut drv) = setup(11);
    let truth = dev
        .lock()
        .unwrap()
        .cell()
        .lock()
        .unwrap()
        .arm
        .params()
        .clone();
    let mut probe = drv.sim_probe();
    let nominal = MotorModel::new(cfg.motors, cfg.limits);
    let arm = ArmModel::from_config(&cfg);
    let plan = CalibrationPlan::raised(&nominal.cfg);
    let cal = calibrate_motors(
        &mut drv,
        &mut probe,
        &arm,
        &nominal,
        &cfg.home,
        &plan,
        |_| {},
    )
    .unwrap();
    for i in 0..5 {
        let f = cal.fits[i];
        for (k, got) in [f.up_per_s, f.down_per_s].into_iter().enumerate() {
            let want = truth.rate[i][k];
            let rel = (got - want).abs() / want;
            eprintln!(
                "motor {i} dir {k}: rate {got:.5} true {want:.5} ({:.1} %)",
                rel * 100.0
            );
            assert!(rel < 0.05, "motor {i} dir {k}: {got} vs true {want}");
        }
        eprintln!(
            "motor {i}: lag {:.0}/{:.0} ms true {:.0}; backlash {:.4} true {:.4}",
            f.lag_up_ms, f.lag_down_ms, truth.lag_ms[i], f.backlash, truth.backlash[i]
        );
        assert!(
            (f.lag_up_ms - truth.lag_ms[i]).abs() < 40.0,
            "motor {i} lag"
        );
        assert!(
            (f.lag_down_ms - truth.lag_ms[i]).abs() < 40.0,
            "motor {i} lag"
        );
        if i < 4 {
            assert!(
                (f.backlash - truth.backlash[i]).abs() < 1.5f64.to_radians(),
                "motor {i} backlash {} vs {}",
                f.backlash.to_degrees(),
                truth.backlash[i].to_degrees()
            );
        }
    }
    // the calibrated model repeats better than the nominal one
    let calibrated = MotorModel::new(cal.apply(&cfg.motors), cfg.limits);
    let nominal = MotorModel::new(cfg.motors, cfg.limits);
    let (_, _, mut d1) = setup(11);
    let mut p1 = d1.sim_probe();
    let before = repeatability(&cfg, &nominal, &mut d1, &mut p1, SPEC, |_, _| {}).unwrap();
    let (_, _, mut d2) = setup(11);
    let mut p2 = d2.sim_probe();
    let after = repeatability(&cfg, &calibrated, &mut d2, &mut p2, SPEC, |_, _| {}).unwrap();
    eprintln!(
        "repeatability mean {:.3} -> {:.3} cm, max {:.3} -> {:.3} cm",
        before.mean_error_cm, after.mean_error_cm, before.max_error_cm, after.max_error_cm
    );
    assert!(after.mean_error_cm < before.mean_error_cm);
}

/// The closed-loop test (`repeatability --closed-loop`): each move is
/// corrected by the camera's look at the markers, judged by the twin's
/// truth. On a twin whose rates are the nominal model's only within 10 %,
/// open loop wanders off by centimetres; the closed loop stays near the
/// target.
#[test]
fn the_closed_loop_repeats_far_better_than_open_loop_on_nominal_rates() {
    use pickcell::cell::eyes::MarkerCamera;
    use pickcell::cell::measure::{ClosedLoop, repeatability_closed_loop};
    use pickcell::sim::camera::SimCamera;
    use pickcell::sim::live::LiveSimCamera;
    use pickcell::vision::calibration::TableMap;

    let seed = 1;
    let (cfg, _dev, mut drv) = setup(seed);
    let motors = MotorModel::new(cfg.motors, cfg.limits);
    let mut probe = drv.sim_probe();
    let open = repeatability(&cfg, &motors, &mut drv, &mut probe, SPEC, |_, _| {}).unwrap();

    let (_, cell, _dev, mut drv) = rig(seed);
    let map = TableMap::load(&cfg.camera.calibration, &cfg.camera.table_calibration).unwrap();
    let camera = LiveSimCamera::new(SimCamera::for_cell(&cfg, 1).unwrap(), cell, 5);
    let mut eyes = MarkerCamera::new(&cfg, camera, map);
    let look = ClosedLoop {
        eyes: &mut eyes,
        steps: cfg.marker.servo_steps,
        tolerance_cm: cfg.marker.servo_tolerance_cm,
        reference: None,
    };
    let mut probe = drv.sim_probe();
    let closed =
        repeatability_closed_loop(&cfg, &motors, &mut drv, &mut probe, look, SPEC, |_, _| {})
            .unwrap();
    assert_eq!(closed.errors_cm.len(), 12);
    assert!(open.mean_error_cm > 2.0, "open loop {open:?}");
    assert!(
        closed.mean_error_cm < 0.25 * open.mean_error_cm && closed.mean_error_cm < 1.5,
        "closed {:.2} cm against open {:.2} cm: {:?}",
        closed.mean_error_cm,
        open.mean_error_cm,
        closed.errors_cm
    );
}
