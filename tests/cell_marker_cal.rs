//! Motor calibration by the gripper marker, as on a real arm: the probe sees
//! only the simulated camera's pictures of the twin (no `SIM POSE`), in
//! process on a virtual clock through the real ArmLink. `SIM POSE` is used
//! only afterwards, to judge the result against the twin's truth.

use std::sync::{Arc, Mutex};

use pickcell::arm::ArmModel;
use pickcell::arm::motion::MotorModel;
use pickcell::cell::drive::LinkDriver;
use pickcell::cell::eyes::LiveSimCamera;
use pickcell::cell::marker_cal::{MarkerProbe, marker_plan};
use pickcell::cell::measure::{MeasureError, RepeatSpec, calibrate_motors, repeatability};
use pickcell::config::CellConfig;
use pickcell::link::client::{ArmLink, LinkOptions};
use pickcell::link::clock::{Clock, VirtualClock};
use pickcell::link::protocol::DeviceState;
use pickcell::sim::arm::SimCell;
use pickcell::sim::camera::SimCamera;
use pickcell::sim::device::{DeviceConfig, SimDevice, SimPort, new_cell};
use pickcell::vision::calibration::TableMap;

type Driver = LinkDriver<SimPort<VirtualClock>, VirtualClock>;

fn setup(cfg: &CellConfig, seed: u64) -> (Arc<Mutex<SimCell>>, Arc<Mutex<SimDevice>>, Driver) {
    let clock = VirtualClock::new();
    let cell = new_cell(cfg, seed);
    let dev = Arc::new(Mutex::new(SimDevice::new(
        cell.clone(),
        DeviceConfig::from_cell(cfg, 1.0),
        clock.now_ms(),
    )));
    let mut link = ArmLink::new(
        SimPort::new(dev.clone(), clock.clone()),
        clock,
        "sim",
        LinkOptions::default(),
    );
    link.hello().unwrap();
    (cell, dev, LinkDriver::new(link))
}

fn shipped_map(cfg: &CellConfig) -> TableMap {
    TableMap::from_config(cfg, std::path::Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap()
}

/// The probe as configured by `probe_cfg`, on the simulated camera of the
/// cell `cfg` describes.
fn marker_probe(
    cfg: &CellConfig,
    probe_cfg: &CellConfig,
    cell: &Arc<Mutex<SimCell>>,
) -> MarkerProbe<LiveSimCamera> {
    let cam = LiveSimCamera::new(SimCamera::for_cell(cfg, 1).unwrap(), cell.clone(), 5);
    MarkerProbe::new(probe_cfg, cam, shipped_map(cfg))
}

const SPEC: RepeatSpec = RepeatSpec {
    target_cm: [13.0, 10.0],
    z_cm: 1.0,
    iterations: 12,
};

#[test]
fn marker_calibration_recovers_the_twins_motors_from_pictures_alone() {
    let cfg = CellConfig::default_cell().unwrap();
    let seed = 11;
    let (cell, _dev, mut drv) = setup(&cfg, seed);
    let truth = cell.lock().unwrap().arm.params().clone();
    let mut probe = marker_probe(&cfg, &cfg, &cell);
    let nominal = MotorModel::new(cfg.motors, cfg.limits);
    let plan = marker_plan(&cfg, &shipped_map(&cfg), &cfg.motors).unwrap();
    let arm = ArmModel::from_config(&cfg);
    let mut seen = Vec::new();
    let cal = calibrate_motors(
        &mut drv,
        &mut probe,
        &arm,
        &nominal,
        &cfg.home,
        &plan,
        |m| seen.push(m.to_string()),
    )
    .unwrap();
    let refined = cal
        .refinement
        .expect("the marker probe refines over the record");
    eprintln!(
        "{} sightings, RMS {:.2} px; {} pictures",
        refined.sightings, refined.rms_px, probe.looks
    );
    assert!(refined.rms_px < 3.0, "{refined:?}");
    assert!(refined.sightings >= 32);
    for i in 0..4 {
        let f = cal.fits[i];
        assert!(f.measured);
        for (k, got) in [f.up_per_s, f.down_per_s].into_iter().enumerate() {
            let want = truth.rate[i][k];
            let rel = (got - want).abs() / want;
            eprintln!(
                "joint {i} dir {k}: {:.2} deg/s, true {:.2} ({:.1} %)",
                got.to_degrees(),
                want.to_degrees(),
                rel * 100.0
            );
            assert!(rel < 0.10, "joint {i} dir {k}: {got} vs true {want}");
        }
        eprintln!(
            "joint {i}: lag {:.0} ms true {:.0}; backlash {:.2} deg true {:.2}",
            f.lag_up_ms,
            truth.lag_ms[i],
            f.backlash.to_degrees(),
            truth.backlash[i].to_degrees()
        );
        assert!(
            (f.lag_up_ms - truth.lag_ms[i]).abs() < 50.0,
            "joint {i} lag"
        );
        assert!(
            (f.backlash - truth.backlash[i]).abs() < 1.5f64.to_radians(),
            "joint {i} backlash"
        );
    }
    // the marker is on the hand: the fingers' opening is not measured
    assert!(!cal.fits[4].measured);
    assert_eq!(cal.fits[4].up_per_s, cfg.motors.rates[4].up_per_s);
    assert!(
        seen.iter()
            .any(|m| m.contains("gripper") && m.contains("nominal"))
    );
    // it ends where it started: at home, within what dead reckoning keeps
    let end = cell.lock().unwrap().true_joints().to_array();
    let home = cfg.home.to_array();
    for i in 0..4 {
        assert!(
            (end[i] - home[i]).abs() < 4f64.to_radians(),
            "joint {i} ends {:.1} deg from home",
            (end[i] - home[i]).to_degrees()
        );
    }

    // judged by the truth: the calibrated model repeats better than nominal
    let calibrated = MotorModel::new(cal.apply(&cfg.motors), cfg.limits);
    let (_, _, mut d1) = setup(&cfg, seed);
    let mut p1 = d1.sim_probe();
    let before = repeatability(&cfg, &nominal, &mut d1, &mut p1, SPEC, |_, _| {}).unwrap();
    let (_, _, mut d2) = setup(&cfg, seed);
    let mut p2 = d2.sim_probe();
    let after = repeatability(&cfg, &calibrated, &mut d2, &mut p2, SPEC, |_, _| {}).unwrap();
    eprintln!(
        "repeatability (SIM POSE truth) mean {:.3} -> {:.3} cm, max {:.3} -> {:.3} cm",
        before.mean_error_cm, after.mean_error_cm, before.max_error_cm, after.max_error_cm
    );
    assert!(after.mean_error_cm < before.mean_error_cm);
}

#[test]
fn an_unseen_marker_stops_the_calibration_with_one_clear_error() {
    let cfg = CellConfig::default_cell().unwrap();
    let (cell, dev, mut drv) = setup(&cfg, 3);
    // the probe looks for a colour the ball does not have
    let mut looking = cfg.clone();
    looking.marker.colour = [20, 220, 40];
    let mut probe = marker_probe(&cfg, &looking, &cell);
    let nominal = MotorModel::new(cfg.motors, cfg.limits);
    let plan = marker_plan(&cfg, &shipped_map(&cfg), &cfg.motors).unwrap();
    let err = calibrate_motors(
        &mut drv,
        &mut probe,
        &ArmModel::from_config(&cfg),
        &nominal,
        &cfg.home,
        &plan,
        |_| {},
    )
    .unwrap_err();
    let msg = err.to_string();
    eprintln!("{msg}");
    assert!(matches!(err, MeasureError::Probe(_)), "{err:?}");
    assert!(msg.contains("marker is not in the picture"), "{msg}");
    // it stopped at the first look: one picture, and the motors are off
    assert_eq!(probe.looks, 1);
    let state = dev.lock().unwrap().state();
    assert_eq!(state, DeviceState::Idle, "the device after the error");
}
