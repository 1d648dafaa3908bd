//! Motor calibration by the gripper marker, as on a real arm: the probe sees
//! only the simulated camera's pictures of the twin (no `SIM POSE`), in
//! process on a virtual clock through the real ArmLink. `SIM POSE` is used
//! only afterwards, to judge the result against the twin's truth.

#![cfg(feature = "sim")]

use std::sync::{Arc, Mutex};

use pickcell::arm::ArmModel;
use pickcell::arm::motion::MotorModel;
use pickcell::cell::marker_cal::MarkerProbe;
use pickcell::cell::marker_plan::marker_plan;
use pickcell::cell::measure::{
    MeasureError, MotorCalibration, ProbeError, RepeatSpec, calibrate_motors, repeatability,
};
use pickcell::config::CellConfig;
use pickcell::link::protocol::DeviceState;
use pickcell::sim::arm::SimCell;
use pickcell::sim::camera::SimCamera;
use pickcell::sim::device::SimDevice;
use pickcell::sim::live::LiveSimCamera;
use pickcell::vision::calibration::TableMap;

mod common;
use common::{Driver, driven_twin};

fn setup(cfg: &CellConfig, seed: u64) -> (Arc<Mutex<SimCell>>, Arc<Mutex<SimDevice>>, Driver) {
    driven_twin(cfg, seed)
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

/// What one marker calibration of a fresh twin did.
struct MarkerRun {
    cal: Result<MotorCalibration, MeasureError>,
    /// the progress lines
    seen: Vec<String>,
    /// pictures looked at
    looks: usize,
    cell: Arc<Mutex<SimCell>>,
    dev: Arc<Mutex<SimDevice>>,
}

/// The marker calibration of twin `seed` of the cell `cfg` describes, with
/// a probe configured by `probe_cfg`, through the shipped calibration.
fn marker_calibration(cfg: &CellConfig, probe_cfg: &CellConfig, seed: u64) -> MarkerRun {
    let (cell, dev, mut drv) = setup(cfg, seed);
    let mut probe = marker_probe(cfg, probe_cfg, &cell);
    let nominal = MotorModel::new(cfg.motors, cfg.limits);
    let plan = marker_plan(probe_cfg, &shipped_map(cfg), &cfg.motors).unwrap();
    let mut seen = Vec::new();
    let cal = calibrate_motors(
        &mut drv,
        &mut probe,
        &ArmModel::from_config(cfg),
        &nominal,
        &cfg.home,
        &plan,
        |m| seen.push(m.to_string()),
    );
    MarkerRun {
        cal,
        seen,
        looks: probe.looks,
        cell,
        dev,
    }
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
    let run = marker_calibration(&cfg, &cfg, seed);
    let (cell, seen) = (run.cell, run.seen);
    let cal = run.cal.unwrap();
    let truth = cell.lock().unwrap().arm.params().clone();
    let nominal = MotorModel::new(cfg.motors, cfg.limits);
    let refined = cal
        .refinement
        .expect("the marker probe refines over the record");
    eprintln!(
        "{} sightings, RMS {:.2} px; {} pictures",
        refined.sightings, refined.rms_px, run.looks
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
    // the finger marker measures the gripper's opening
    let g = cal.fits[4];
    assert!(g.measured);
    for (k, got) in [g.up_per_s, g.down_per_s].into_iter().enumerate() {
        let want = truth.rate[4][k];
        eprintln!(
            "gripper dir {k}: {got:.3} cm/s, true {want:.3} ({:.1} %)",
            (got / want - 1.0) * 100.0
        );
        assert!((got - want).abs() / want < 0.10, "gripper dir {k}");
    }
    assert!((g.lag_up_ms - truth.lag_ms[4]).abs() < 50.0, "gripper lag");
    assert!(!seen.iter().any(|m| m.contains("nominal")), "{seen:?}");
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
    // and the pose estimate it drove by (the cell's filter) knows where it
    // is: the truth within 3 sd of it in every rotary joint
    let est = cal.ended.expect("the calibration's pose estimate");
    let (mean, sd) = (est.joints().to_array(), est.sd());
    for i in 0..4 {
        let z = (end[i] - mean[i]).abs() / sd[i];
        eprintln!(
            "joint {i}: truth {:.2} deg from the estimate, sd {:.2} deg",
            (end[i] - mean[i]).to_degrees(),
            sd[i].to_degrees()
        );
        assert!(z < 3.0, "joint {i}: {z:.1} sd from the estimate");
        assert!(sd[i] < 4f64.to_radians(), "joint {i}: sd {}", sd[i]);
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
    // the probe looks for a colour the ball does not have
    let mut looking = cfg.clone();
    looking.marker.colour = [20, 220, 40];
    let run = marker_calibration(&cfg, &looking, 3);
    let err = run.cal.unwrap_err();
    let msg = err.to_string();
    eprintln!("{msg}");
    assert!(
        matches!(
            err,
            MeasureError::Probe(ProbeError::NotSeen { key: "colour", .. })
        ),
        "{err:?}"
    );
    assert!(msg.contains("marker is not in the picture"), "{msg}");
    // it stopped at the first look: one picture, and the motors are off
    assert_eq!(run.looks, 1);
    let state = run.dev.lock().unwrap().state();
    assert_eq!(state, DeviceState::Idle, "the device after the error");
}

/// A study, not a check: the marker calibration's rate errors against the
/// truth over several twins (`PICKCELL_TWINS=1,2,3`, default 1 - 9;
/// `PICKCELL_REPEATS=N` rounds of pulses instead of the shipped). Run it
/// with `cargo test --release --test cell_marker_cal study -- --ignored
/// --nocapture`; docs/marker.md quotes it.
#[test]
#[ignore]
fn study_marker_calibration_over_twins() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .try_init();
    let cfg = CellConfig::default_cell().unwrap();
    let twins: Vec<u64> = std::env::var("PICKCELL_TWINS")
        .ok()
        .map(|s| s.split(',').filter_map(|t| t.trim().parse().ok()).collect())
        .unwrap_or_else(|| (1..=9).collect());
    // PICKCELL_TRUE_LENS=1: the probe sees through the simulated camera's
    // true lens and pose instead of the shipped calibration (a diagnostic)
    let mut map = shipped_map(&cfg);
    if std::env::var("PICKCELL_TRUE_LENS").is_ok() {
        let t = pickcell::sim::camera::TrueCamera::for_cell(&cfg, 1);
        let mut cam = map.camera.clone();
        (cam.fx, cam.fy, cam.cx, cam.cy, cam.dist) = (t.fx, t.fy, t.cx, t.cy, t.dist.to_vec());
        let mut table = map.table.clone();
        table.camera_position_cm = t.position_cm;
        table.camera_rotation = t.rotation;
        map = TableMap::new(cam, table).unwrap();
    }
    let nominal = MotorModel::new(cfg.motors, cfg.limits);
    let mut plan = marker_plan(&cfg, &map, &cfg.motors).unwrap();
    if let Some(r) = std::env::var("PICKCELL_REPEATS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        plan.repeats = r;
    }
    let arm = ArmModel::from_config(&cfg);
    let mut worst = [0.0f64; 5];
    for &seed in &twins {
        let (cell, _dev, mut drv) = setup(&cfg, seed);
        let truth = cell.lock().unwrap().arm.params().clone();
        let cam = LiveSimCamera::new(SimCamera::for_cell(&cfg, 1).unwrap(), cell.clone(), 5);
        let mut probe = MarkerProbe::new(&cfg, cam, map.clone());
        let cal = match calibrate_motors(
            &mut drv,
            &mut probe,
            &arm,
            &nominal,
            &cfg.home,
            &plan,
            |m| eprintln!("twin {seed}: {m}"),
        ) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("twin {seed}: FAILED {e}");
                continue;
            }
        };
        let mut line = format!("twin {seed}:");
        for (i, w) in worst.iter_mut().enumerate().take(4) {
            let f = cal.fits[i];
            for (k, got) in [f.up_per_s, f.down_per_s].into_iter().enumerate() {
                let rel = (got / truth.rate[i][k] - 1.0) * 100.0;
                *w = w.max(rel.abs());
                line += &format!(" {rel:+.1}");
            }
            line += " |";
        }
        let g = cal.fits[4];
        for (k, got) in [g.up_per_s, g.down_per_s].into_iter().enumerate() {
            let rel = (got / truth.rate[4][k] - 1.0) * 100.0;
            worst[4] = worst[4].max(rel.abs());
            line += &format!(" {rel:+.1}");
        }
        line += &format!(" (lag {:.0}/{:.0} ms) |", g.lag_up_ms, truth.lag_ms[4]);
        let end = cell.lock().unwrap().true_joints().to_array();
        let off: Vec<String> = (0..4)
            .map(|i| format!("{:.1}", (end[i] - cfg.home.to_array()[i]).to_degrees()))
            .collect();
        eprintln!(
            "{line} rms {:.2} px; ends {} deg from home",
            cal.refinement.map_or(f64::NAN, |r| r.rms_px),
            off.join(" ")
        );
    }
    eprintln!(
        "worst rate error %: base {:.1} shoulder {:.1} elbow {:.1} wrist {:.1} gripper {:.1}",
        worst[0], worst[1], worst[2], worst[3], worst[4]
    );
}

#[test]
fn without_a_finger_marker_the_gripper_keeps_its_nominal_timing() {
    let mut cfg = CellConfig::default_cell().unwrap();
    cfg.marker.finger = None;
    let run = marker_calibration(&cfg, &cfg, 4);
    let (cal, seen) = (run.cal.unwrap(), run.seen);
    assert!((0..4).all(|i| cal.fits[i].measured));
    assert!(!cal.fits[4].measured);
    assert_eq!(cal.fits[4].up_per_s, cfg.motors.rates[4].up_per_s);
    assert!(
        seen.iter()
            .any(|m| m.contains("gripper") && m.contains("nominal")),
        "{seen:?}"
    );
}
