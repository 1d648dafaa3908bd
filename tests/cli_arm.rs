//! The `pickcell` binary's arm commands, run as a user would.

use std::process::Command;

fn pickcell(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .args(args)
        .output()
        .expect("runs")
}

fn json(out: &std::process::Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is JSON ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

#[test]
fn ik_seed_target_straight_down() {
    let out = pickcell(&["ik", "13", "10", "1", "--json"]);
    assert!(out.status.success());
    let v = json(&out);
    assert_eq!(v["reachable"], true);
    assert!((v["pitch_deg"].as_f64().unwrap() + 90.0).abs() < 1e-9);
    let tip: Vec<f64> = v["tip_cm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(
        (tip[0] - 13.0).abs() < 1e-3 && (tip[1] - 10.0).abs() < 1e-3 && (tip[2] - 1.0).abs() < 1e-3
    );
    let ms = v["motor_ms"].as_array().unwrap();
    assert_eq!(ms.len(), 5);
    assert!(ms.iter().take(4).any(|m| m.as_i64().unwrap() != 0));
}

#[test]
fn ik_unreachable_exits_2_with_json_error() {
    let out = pickcell(&["ik", "15", "40", "1", "--json"]);
    assert_eq!(out.status.code(), Some(2));
    let v = json(&out);
    assert_eq!(v["reachable"], false);
    assert!(v["error"].as_str().unwrap().contains("out of reach"));
}

#[test]
fn fk_inverts_ik() {
    let v = json(&pickcell(&["ik", "13", "10", "1", "--json"]));
    let a: Vec<String> = ["base_deg", "shoulder_deg", "elbow_deg", "wrist_deg"]
        .iter()
        .map(|k| v[k].as_f64().unwrap().to_string())
        .collect();
    let out = pickcell(&["fk", &a[0], &a[1], &a[2], &a[3], "--json"]);
    assert!(out.status.success());
    let f = json(&out);
    let tip = f["tip_cm"].as_array().unwrap();
    assert!((tip[0].as_f64().unwrap() - 13.0).abs() < 1e-6);
    assert!((tip[1].as_f64().unwrap() - 10.0).abs() < 1e-6);
    assert!((f["pitch_deg"].as_f64().unwrap() + 90.0).abs() < 1e-6);
}

#[test]
fn config_check_reports_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    let text =
        pickcell::config::DEFAULT_CELL_TOML.replacen("upper_arm_cm = 9.0", "upper_arm_cm = -1", 1);
    std::fs::write(&p, text).unwrap();
    let out = pickcell(&["config", "check", p.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(
        err.contains("bad.toml") && err.contains("arm.upper_arm_cm"),
        "{err}"
    );
    let ok = pickcell(&["config", "check", "--json"]);
    assert!(ok.status.success());
    assert_eq!(json(&ok)["valid"], true);
}

#[test]
fn workspace_png_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("ws.png");
    let out = pickcell(&["workspace", "--png", p.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&p).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
}

#[test]
fn plan_prints_a_full_pick_and_place() {
    let out = pickcell(&["plan", "13", "10", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json(&out);
    let steps = v["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 9);
    assert_eq!(steps[8]["step"], "home");
    assert!(v["total_ms"].as_u64().unwrap() > 1000);
    // an infeasible grasp angle is one clear error
    let bad = pickcell(&["plan", "13", "10", "--angle", "0"]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("grasp angle infeasible"));
}

#[cfg(feature = "sim")]
#[test]
fn calibrate_motors_by_the_marker_against_the_twin() {
    let dir = std::env::temp_dir().join(format!("pickcell-cal-{}", std::process::id()));
    let out_file = dir.join("motors.toml");
    let out = pickcell(&[
        "calibrate",
        "motors",
        "--sim",
        "--seed",
        "4",
        "--speed",
        "40",
        "--probe",
        "marker",
        "--out",
        out_file.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j = json(&out);
    assert_eq!(j["probe"], "marker");
    let fits = j["fits"].as_array().unwrap();
    assert_eq!(fits.len(), 5);
    // the shipped cell has a finger marker: the gripper is measured too
    assert!(fits.iter().all(|f| f["measured"] == true), "{fits:?}");
    let rms = j["refinement"]["rms_px"].as_f64().unwrap();
    assert!(rms < 3.0, "RMS {rms} px");
    // the file it wrote is a motor model the other commands accept
    let text = std::fs::read_to_string(&out_file).unwrap();
    assert!(text.contains("[motors.wrist]"), "{text}");
    let rep = pickcell(&[
        "repeatability",
        "--sim",
        "--seed",
        "4",
        "--speed",
        "40",
        "--iterations",
        "3",
        "--motors",
        out_file.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        rep.status.success(),
        "{}",
        String::from_utf8_lossy(&rep.stderr)
    );
    assert_eq!(json(&rep)["errors_cm"].as_array().unwrap().len(), 3);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn calibrate_motors_refuses_what_cannot_work_before_moving() {
    // the operator cannot type in joint angles
    #[cfg(feature = "sim")]
    {
        let out = pickcell(&["calibrate", "motors", "--sim", "--probe", "operator"]);
        assert_eq!(out.status.code(), Some(1));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--probe operator"), "{err}");
    }
    // `calibrate motors` on a port that does not exist: exit 1, one line
    let on_no_port = |probe: &str| {
        let out = pickcell(&[
            "calibrate",
            "motors",
            "--port",
            "/dev/null-no-such-port",
            "--probe",
            probe,
            // past the home confirmation (stdin is no terminal here), to the port
            "--home-confirmed",
        ]);
        assert_eq!(out.status.code(), Some(1));
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(err.lines().count() == 1, "{err}");
        err
    };
    // the marker on a port needs a real camera: said before the port is
    // touched, in one line naming the config
    let err = on_no_port("marker");
    assert!(
        err.contains("camera.source") && err.contains("--camera"),
        "{err}"
    );
    assert!(!err.contains("no-such-port"), "the port came first: {err}");
    // no such port: one line naming it
    #[cfg(feature = "sim")]
    {
        let err = on_no_port("pose");
        assert!(err.contains("/dev/null-no-such-port"), "{err}");
    }
}
