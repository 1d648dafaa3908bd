//! A short dry run as the operator runs it: the real binary, the simulated
//! device on a real pty, the simulated camera, the shipped calibration,
//! started from a directory that is not the checkout.

#![cfg(feature = "sim")]

use std::process::Command;

#[test]
fn short_dry_run_over_a_real_pty_writes_its_report() {
    let dir = tempfile::tempdir().unwrap();
    let rep = dir.path().join("report");
    // from elsewhere: the embedded default finds its calibration and
    // models under the data root, not the working directory
    let out = Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .current_dir(dir.path())
        .args([
            "dry-run", "--cycles", "2", "--speed", "20", "--json", "--report",
        ])
        .arg(&rep)
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    assert_eq!(v["cycles"], 2);
    let successes = v["successes"].as_u64().unwrap();
    let failures: u64 = v["failures"]
        .as_object()
        .unwrap()
        .values()
        .map(|n| n.as_u64().unwrap())
        .sum();
    assert_eq!(successes + failures, 2, "every cycle has one outcome: {v}");
    // the unattended cell takes parts: the figures below are about picks
    assert!(successes >= 1, "no cycle succeeded: {v}");
    let rate = v["success_rate"].as_f64().unwrap();
    assert!((rate - successes as f64 / 2.0).abs() < 1e-9);
    assert!(v["median_locate_ms"].as_f64().unwrap() > 0.0);
    for f in ["report.json", "cycles.csv", "timings.png", "table.png"] {
        let p = rep.join(f);
        assert!(p.is_file(), "{} written", p.display());
    }
    let csv = std::fs::read_to_string(rep.join("cycles.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "header + one line per cycle");
    // the full report has the per-cycle rows with localization of the target
    let full: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rep.join("report.json")).unwrap()).unwrap();
    let rows = full["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    // unattended, as pick runs: the operator touched the arm only after a fault
    assert!(rows[0]["intervention"].is_null(), "{}", rows[0]);
    let touched = rows.iter().filter(|r| !r["intervention"].is_null()).count();
    assert_eq!(v["interventions"].as_u64(), Some(touched as u64), "{v}");
    assert_eq!(v["operator_rehome"], false);
    for r in rows.iter().filter(|r| r["outcome"] == "success") {
        // a part was taken, so the fingers closed near the planned point
        let g = &r["grasp_error"];
        let across = g["across_cm"].as_f64().expect("a grasp error");
        assert!(across.abs() < 2.0, "{g}");
        assert!(g["height_cm"].as_f64().unwrap().abs() < 3.0, "{g}");
    }
    for r in rows {
        if let Some(e) = r["error_cm"].as_f64() {
            // the localizer and calibration put the target on the object
            assert!(e < 0.5, "target {} cm from the true object", e);
        }
    }
}

#[test]
fn hand_re_homing_is_opt_in_and_counted_as_an_intervention() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "dry-run",
            "--cycles",
            "2",
            "--speed",
            "20",
            "--operator-rehome",
            "--report",
        ])
        .arg(dir.path())
        .output()
        .expect("runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let full: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap())
            .unwrap();
    let rows = full["rows"].as_array().unwrap();
    // the arm is put at home once at the start, by hand again before cycle 2
    assert!(rows[0]["intervention"].is_null(), "{}", rows[0]);
    let second = rows[1]["intervention"].as_str().unwrap_or_default();
    assert!(second.contains("by hand"), "{}", rows[1]);
    assert_eq!(full["interventions"], 1);
    assert!(text.contains("1 intervention ("), "{text}");
    let csv = std::fs::read_to_string(dir.path().join("cycles.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = header.iter().position(|c| *c == "intervention");
    let col = col.unwrap_or_else(|| panic!("no intervention column: {csv}"));
    // counted from the end: the quoted message before it may hold commas
    let from_end = header.len() - 1 - col;
    let second = csv.lines().nth(2).unwrap().rsplit(',').nth(from_end);
    assert!(second.is_some_and(|f| f.contains("by hand")), "{csv}");
}

#[test]
fn dry_run_rejects_bad_options_with_one_line() {
    let out = Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["dry-run", "--cycles", "0"])
        .output()
        .expect("runs");
    // a usage error: exit code 2, as clap's
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("--cycles"), "{err}");
}
