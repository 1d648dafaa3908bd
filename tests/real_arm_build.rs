//! The real-arm build (`cargo test --no-default-features`): the binary has
//! no twin, no simulated camera and no way to read the simulator's true
//! pose. These tests run only in that build; `make test` runs them.

#![cfg(not(feature = "sim"))]

fn pickcell(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .args(args)
        .output()
        .expect("run pickcell")
}

fn text(out: &std::process::Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn the_simulator_commands_are_not_in_the_real_arm_build() {
    let help = text(&pickcell(&["--help"]));
    assert!(help.contains("pick"), "{help}");
    for gone in ["dry-run", "sim-device", "sim-camera", "bench-sift"] {
        assert!(!help.contains(gone), "`{gone}` in a real-arm build: {help}");
        let out = pickcell(&[gone]);
        assert_eq!(out.status.code(), Some(2), "{gone}: {}", text(&out));
    }
    let dataset = text(&pickcell(&["dataset", "--help"]));
    assert!(dataset.contains("targets"), "{dataset}");
    assert!(!dataset.contains("generate"), "{dataset}");
}

#[test]
fn no_sim_flag_and_no_pose_probe_on_the_arm_commands() {
    for cmd in [&["calibrate", "motors"][..], &["repeatability"][..]] {
        let mut args = cmd.to_vec();
        args.push("--help");
        let help = text(&pickcell(&args));
        assert!(help.contains("--port"), "{cmd:?}: {help}");
        assert!(!help.contains("--sim"), "{cmd:?}: {help}");
        assert!(!help.contains("SIM POSE"), "{cmd:?}: {help}");
    }
    let mut args = vec!["repeatability", "--port", "/dev/null-no-such-port"];
    args.extend(["--probe", "pose"]);
    let out = pickcell(&args);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("possible values"), "{}", text(&out));
}

#[test]
fn sift_model_without_a_picture_says_the_build_cannot_render() {
    let dir = std::env::temp_dir().join(format!("pickcell-real-{}", std::process::id()));
    let out = pickcell(&[
        "sift-model",
        "--class",
        "matchbox",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(text(&out).contains("--image"), "{}", text(&out));
    let _ = std::fs::remove_dir_all(&dir);
}
