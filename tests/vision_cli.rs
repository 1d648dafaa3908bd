//! The vision commands through the real binary: JSON shapes, files written,
//! and one clear error line with a non-zero exit.

#![cfg(feature = "sim")]

use std::process::Command;

const DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

fn pickcell() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pickcell"))
}

#[test]
fn locate_json_and_annotation() {
    let dir = tempfile::tempdir().unwrap();
    let ann = dir.path().join("ann.png");
    let out = pickcell()
        .args([
            "locate",
            "--json",
            "--model",
            // a class of the config (the SIFT paper's textured box)
            &format!("matchbox={DATA}/box.png"),
            &format!("{DATA}/box_in_scene.png"),
            &format!("{DATA}/baboon.jpg"),
            "--annotate",
        ])
        .arg(&ann)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "one JSON object per image");
    let first = &lines[0];
    assert!(
        first["image"]
            .as_str()
            .unwrap()
            .ends_with("box_in_scene.png")
    );
    assert!(first["ms"].as_f64().unwrap() > 0.0);
    let d = &first["detections"][0];
    assert_eq!(d["class"], "matchbox");
    for key in ["center_px", "center_minmax_px"] {
        assert_eq!(d[key].as_array().unwrap().len(), 2, "{key}");
    }
    assert!(d["angle_deg"].is_number() && d["score"].is_number());
    assert!(d["inliers"].as_u64().unwrap() >= 10);
    assert_eq!(lines[1]["detections"].as_array().unwrap().len(), 0);
    assert!(dir.path().join("ann-1.png").is_file());
    assert!(dir.path().join("ann-2.png").is_file());
}

#[test]
fn calibrate_camera_json_on_opencv_samples() {
    let dir = tempfile::tempdir().unwrap();
    let out_file = dir.path().join("camera.toml");
    let out = pickcell()
        .args([
            "calibrate",
            "camera",
            "--images",
            &format!("{DATA}/left[0-9]*.jpg"),
            "--board",
            "9x6",
            "--square-mm",
            "25",
            "--fix-aspect",
            "--json",
            "--out",
        ])
        .arg(&out_file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in ["fx", "fy", "cx", "cy", "rms_px"] {
        assert!(v[key].is_number(), "{key}");
    }
    assert_eq!(v["dist"].as_array().unwrap().len(), 5);
    assert_eq!(v["views_used"].as_array().unwrap().len(), 13);
    assert_eq!(v["views_rejected"].as_array().unwrap().len(), 0);
    assert!(v["rms_px"].as_f64().unwrap() <= 0.45);
    let text = std::fs::read_to_string(&out_file).unwrap();
    assert!(text.starts_with("# pickcell camera calibration"));
}

#[test]
fn errors_are_one_line_naming_the_file() {
    let out = pickcell()
        .args([
            "calibrate",
            "table",
            "--image",
            "/nonexistent/table.png",
            "--board",
            "9x6",
            "--camera",
            "/nonexistent/camera.toml",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("/nonexistent/camera.toml"), "{err}");

    let out = pickcell()
        .args([
            "locate",
            "--model",
            "battery=/nonexistent/x.png",
            "/nonexistent/a.png",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/x.png"), "{err}");
}

#[test]
fn sim_camera_table_board_then_calibrate_table() {
    let dir = tempfile::tempdir().unwrap();
    let img = dir.path().join("t.png");
    let st = pickcell()
        .args(["sim-camera", "table-board", "--out"])
        .arg(&img)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let out_file = dir.path().join("table.toml");
    let root = env!("CARGO_MANIFEST_DIR");
    let out = pickcell()
        .args([
            "calibrate",
            "table",
            "--board",
            "9x6",
            "--square-mm",
            "20",
            "--origin-cm",
            "7,15",
            "--json",
            "--image",
        ])
        .arg(&img)
        .arg("--camera")
        .arg(format!("{root}/calibration/camera.toml"))
        .arg("--out")
        .arg(&out_file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["residual_rms_mm"].as_f64().unwrap() < 0.5);
    assert_eq!(v["points"], 54);
    assert!(out_file.is_file());
}
