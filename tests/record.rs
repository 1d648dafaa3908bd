//! The flight recorder: a dry run recorded with `--record`, read back by the
//! `mcap` crate and by Python's `mcap` package, and replayed.

#![cfg(feature = "sim")]

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use serde_json::Value;

mod common;

fn pickcell() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pickcell"))
}

/// Messages per topic, and the bodies of some, from the `mcap` crate.
fn read_back(path: &Path) -> (BTreeMap<String, usize>, Vec<(String, Value)>) {
    let bytes = std::fs::read(path).unwrap();
    let mut counts = BTreeMap::new();
    let mut bodies = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *counts.entry(m.channel.topic.clone()).or_insert(0) += 1;
        assert_eq!(m.channel.message_encoding, "json");
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let v: Value = serde_json::from_slice(&m.data).unwrap();
        if m.channel.topic != "/camera" {
            bodies.push((m.channel.topic.clone(), v));
        } else {
            assert_eq!(schema.name, "foxglove.CompressedImage");
            assert_eq!(v["format"], "jpeg");
            let id = v["frame_id"].as_str().unwrap().to_string();
            bodies.push(("/camera".into(), Value::String(id)));
        }
    }
    (counts, bodies)
}

#[test]
fn a_recorded_dry_run_holds_every_frame_command_and_cycle() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.mcap");
    let report = dir.path().join("report");
    let out = pickcell()
        .args([
            "dry-run",
            "--cycles",
            "2",
            "--seed",
            "5",
            "--speed",
            "50",
            // the calibration's pictures come from a second view of the camera
            "--calibrate-motors",
            "--record",
        ])
        .arg(&file)
        .arg("--report")
        .arg(&report)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (counts, bodies) = read_back(&file);
    eprintln!("{counts:?}");
    // the cycles: as many as ran, with the report's outcomes
    let rep: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("report.json")).unwrap())
            .unwrap();
    let outcomes: Vec<&str> = rep["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["outcome"].as_str().unwrap())
        .collect();
    let recorded: Vec<&str> = bodies
        .iter()
        .filter(|(t, _)| t == "/cycle")
        .map(|(_, v)| v["outcome"].as_str().unwrap())
        .collect();
    assert_eq!(recorded, outcomes);
    // every frame the camera gave, none lost: each source's running
    // numbers are consecutive from 0 (the simulated camera counts them)
    let mut by_source: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for (t, v) in &bodies {
        if t == "/camera" {
            let id = v.as_str().unwrap();
            let (src, k) = id.rsplit_once('#').unwrap();
            by_source
                .entry(src.into())
                .or_default()
                .push(k.parse().unwrap());
        }
    }
    // the cell's camera and the calibration's marker probe, each frame
    // under its own name
    assert_eq!(by_source.len(), 2, "{:?}", by_source.keys());
    for (src, ks) in &by_source {
        let want: Vec<u64> = (0..ks.len() as u64).collect();
        assert_eq!(ks, &want, "frames of {src}");
    }
    // every MOVE the gate sent went out on the link as a MOVE line
    let moves = bodies
        .iter()
        .filter(|(t, v)| t == "/motor_command" && v.get("sent").is_some())
        .count();
    let move_lines = bodies
        .iter()
        .filter(|(t, v)| t == "/link/out" && v["line"].as_str().unwrap().contains(" MOVE "))
        .count();
    assert!(moves > 10, "{moves} moves");
    assert!(
        move_lines >= moves,
        "{move_lines} MOVE lines for {moves} commands"
    );
    // the moves each cycle reports add up to the commands recorded during
    // the cycles (the rest: homing after the last)
    let reported: u64 = rep["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["moves"].as_u64().unwrap())
        .sum();
    assert!(
        reported as usize <= moves,
        "{reported} reported, {moves} recorded"
    );
    for t in ["/pose", "/state", "/link/in", "/detections"] {
        assert!(counts.get(t).copied().unwrap_or(0) > 0, "no {t}");
    }

    // Python's mcap package reads the same counts
    let py = Path::new(env!("CARGO_MANIFEST_DIR")).join("third_party/python");
    let script = r#"
import sys, json, collections
from mcap.reader import make_reader
counts = collections.Counter()
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages():
        counts[channel.topic] += 1
print(json.dumps(counts))
"#;
    let out = Command::new("python3")
        .env("PYTHONPATH", &py)
        .args(["-c", script])
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python mcap (scripts/setup.sh installs it in third_party/python): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py_counts: BTreeMap<String, usize> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(py_counts, counts);

    // replay prints the cycle table and writes the first cycle's frames
    let frames = dir.path().join("frames");
    let out = pickcell()
        .arg("replay")
        .arg(&file)
        .args(["--cycle", "1", "--frames"])
        .arg(&frames)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for o in &outcomes {
        assert!(text.contains(o), "{text}");
    }
    assert!(text.contains("2 cycles"), "{text}");
    let written = std::fs::read_dir(&frames).unwrap().count();
    assert!(written > 0);
}

#[test]
fn replay_of_a_file_that_is_not_a_recording_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("not.mcap");
    std::fs::write(&file, b"hello").unwrap();
    let out = pickcell().arg("replay").arg(&file).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not.mcap"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

#[test]
fn a_recording_that_cannot_be_made_stops_the_run_before_it_starts() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("no-such-dir").join("run.mcap");
    let out = pickcell()
        .args(["dry-run", "--cycles", "1", "--record"])
        .arg(&file)
        .arg("--report")
        .arg(dir.path().join("report"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("run.mcap") && err.contains("cannot create"),
        "{err}"
    );
    // nothing ran: no cycle line, no report
    assert!(!String::from_utf8_lossy(&out.stdout).contains("success"));
    assert!(!dir.path().join("report").join("report.json").exists());
}

#[test]
fn a_refused_move_is_recorded_with_why_and_never_sent() {
    use pickcell::arm::ArmModel;
    use pickcell::arm::motion::MotorModel;
    use pickcell::cell::gate::MotionGate;
    use pickcell::config::CellConfig;
    let cfg = CellConfig::default_cell().unwrap();
    let (_cell, _dev, mut drv) = common::driven_twin(&cfg, 3);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("refused.mcap");
    pickcell::record::start(&file).unwrap();
    let gate = MotionGate::new(ArmModel::from_config(&cfg), cfg.motors.max_move_ms);
    let motors = MotorModel::new(cfg.motors, cfg.limits);
    // no confirmed pose: the gate must refuse
    let r = gate.run(&mut drv, None, &motors, &[300, 0, 0, 0, 0]);
    let summary = pickcell::record::finish()
        .unwrap()
        .expect("a recording ran");
    assert!(r.is_err());
    assert_eq!(summary.messages.get("/motor_command"), Some(&1));
    let (_, bodies) = read_back(&file);
    let cmds: Vec<&Value> = bodies
        .iter()
        .filter(|(t, _)| t == "/motor_command")
        .map(|(_, v)| v)
        .collect();
    assert_eq!(cmds[0]["refused"], serde_json::json!([300, 0, 0, 0, 0]));
    assert!(cmds[0].get("sent").is_none());
    let why = cmds[0]["why"].as_str().unwrap();
    assert!(why.contains("not confirmed"), "{why}");
    // and no MOVE went out on the link (the motors-off STOP did)
    assert!(
        !bodies
            .iter()
            .any(|(t, v)| t == "/link/out" && v["line"].as_str().unwrap().contains(" MOVE ")),
        "{bodies:?}"
    );
}
