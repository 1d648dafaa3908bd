//! Every bad cell file gets one error that names the file and the key.

use std::path::Path;

use pickcell::config::{CellConfig, ConfigError, DEFAULT_CELL_TOML};

const FILE: &str = "cells/test.toml";

fn load(text: &str) -> Result<CellConfig, ConfigError> {
    CellConfig::from_toml_str(text, Path::new(FILE))
}

/// Replace exactly one occurrence of `from` in the default cell.
fn edit(from: &str, to: &str) -> String {
    assert_eq!(
        DEFAULT_CELL_TOML.matches(from).count(),
        1,
        "`{from}` must occur once in the default cell"
    );
    DEFAULT_CELL_TOML.replacen(from, to, 1)
}

fn expect_key(text: &str, key: &str, reason_part: &str) {
    let e = load(text).expect_err("must be rejected");
    let msg = e.to_string();
    assert!(msg.starts_with(FILE), "names the file: {msg}");
    assert_eq!(e.key(), Some(key), "key of: {msg}");
    assert!(msg.contains(key), "names the key: {msg}");
    assert!(msg.contains(reason_part), "says why ({reason_part}): {msg}");
}

#[test]
fn default_cell_is_valid() {
    let c = CellConfig::default_cell().unwrap();
    assert_eq!(c.classes.len(), 7);
    assert!((c.geometry.upper_arm_cm - 9.0).abs() < 1e-12);
    assert!((c.limits.rotary_rad[0].max.to_degrees() - 120.0).abs() < 1e-9);
    assert!((c.motors.rates[1].up_per_s.to_degrees() - 10.0).abs() < 1e-9);
}

#[test]
fn the_embedded_default_finds_its_files_from_any_directory() {
    let c = CellConfig::default_cell().unwrap();
    for p in [
        &c.camera.calibration,
        &c.camera.table_calibration,
        &c.localizer.unet_model,
    ] {
        assert!(p.is_absolute() && p.is_file(), "{}", p.display());
    }
    assert!(
        c.localizer.sift_models.is_dir(),
        "{}",
        c.localizer.sift_models.display()
    );
    assert!(
        !c.camera
            .calibration
            .components()
            .any(|x| x.as_os_str() == ".."),
        "a plain path: {}",
        c.camera.calibration.display()
    );
}

#[test]
fn a_cell_files_relative_paths_are_taken_from_its_folder() {
    let dir = tempfile::tempdir().unwrap();
    let cell = dir.path().join("cells/a.toml");
    std::fs::create_dir_all(cell.parent().unwrap()).unwrap();
    let text = edit(
        "table_calibration = \"../calibration/table.toml\"",
        "table_calibration = \"/srv/cell/table.toml\"",
    );
    std::fs::write(&cell, text).unwrap();
    let c = CellConfig::load(&cell).unwrap();
    // relative: from the file's folder, `..` taken out
    assert_eq!(
        c.camera.calibration,
        dir.path().join("calibration/camera.toml")
    );
    assert_eq!(c.localizer.sift_models, dir.path().join("models/sift"));
    // absolute: as written
    assert_eq!(
        c.camera.table_calibration,
        Path::new("/srv/cell/table.toml")
    );
}

#[test]
fn pickcell_data_moves_the_embedded_defaults_files() {
    // the binary, so that the variable is its own; a missing calibration
    // is one line naming the file under the data root
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .env("PICKCELL_DATA", "/nonexistent/pickcell")
        .current_dir(std::env::temp_dir())
        // `pick` reads the calibration before it opens the port (in a
        // build with or without the simulator)
        .args(["pick", "--port", "/nonexistent/tty", "--home-confirmed"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/nonexistent/pickcell/calibration/camera.toml"),
        "{err}"
    );
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
}

#[test]
fn missing_file_names_the_file() {
    let e = CellConfig::load(Path::new("/nonexistent/cell.toml")).unwrap_err();
    assert!(matches!(e, ConfigError::Read { .. }));
    assert!(e.to_string().contains("/nonexistent/cell.toml"), "{e}");
}

#[test]
fn syntax_error_gives_the_line() {
    let text = edit("forearm_cm = 11.3", "forearm_cm = = 11.3");
    let line = text
        .lines()
        .position(|l| l.starts_with("forearm_cm = ="))
        .unwrap()
        + 1;
    match load(&text).unwrap_err() {
        ConfigError::Syntax { file, line: l, .. } => {
            assert_eq!(file, Path::new(FILE));
            assert_eq!(l, line);
        }
        other => panic!("expected a syntax error, got {other}"),
    }
}

#[test]
fn unknown_key_is_named() {
    let text = edit("forearm_cm = 11.3", "forearm_cm = 11.3\nforarm_length = 3");
    let e = load(&text).unwrap_err();
    let msg = e.to_string();
    assert!(msg.starts_with(FILE), "{msg}");
    assert!(msg.contains("forarm_length"), "{msg}");
    assert!(msg.contains("arm"), "{msg}");
}

#[test]
fn wrong_type_names_the_key() {
    let text = edit("baud = 115200", "baud = \"fast\"");
    expect_key(&text, "serial.baud", "invalid type");
}

#[test]
fn missing_key_is_named() {
    let text = edit("gripper_cm = 10.0 ", "# removed ");
    let e = load(&text).unwrap_err();
    let msg = e.to_string();
    assert!(msg.starts_with(FILE) && msg.contains("gripper_cm"), "{msg}");
}

#[test]
fn negative_length_is_non_physical() {
    expect_key(
        &edit("upper_arm_cm = 9.0", "upper_arm_cm = -9.0"),
        "arm.upper_arm_cm",
        "must be positive",
    );
}

#[test]
fn limit_min_above_max() {
    expect_key(
        &edit("elbow_deg = [-150.0, 110.0]", "elbow_deg = [110.0, -150.0]"),
        "joints.elbow_deg",
        "greater than max",
    );
}

#[test]
fn home_outside_limits() {
    expect_key(
        &edit("wrist_deg = -30.0", "wrist_deg = 45.0"),
        "home.wrist_deg",
        "outside joints.wrist_deg",
    );
}

#[test]
fn zero_rate_is_non_physical() {
    expect_key(
        &edit("up_deg_s = 25.0", "up_deg_s = 0.0"),
        "motors.wrist.up_deg_s",
        "must be positive",
    );
}

#[test]
fn unknown_localizer_kind() {
    expect_key(
        &edit("kind = \"sift\"", "kind = \"yolo\""),
        "localizer.kind",
        "must be `sift` or `unet`",
    );
}

#[test]
fn class_too_wide_for_the_gripper() {
    expect_key(
        &edit("grip_width_cm = 3.6", "grip_width_cm = 4.4"),
        "classes[5].grip_width_cm",
        "does not fit",
    );
}

#[test]
fn nan_is_rejected() {
    expect_key(
        &edit("base_x_cm = 15.0", "base_x_cm = nan"),
        "table.base_x_cm",
        "finite",
    );
}

#[test]
fn finger_marker_colours_must_be_saturated_and_apart_from_the_ball() {
    let line = "finger_colour = [30, 200, 230]";
    expect_key(
        &edit(line, "finger_colour = [120, 120, 130]"),
        "marker.finger_colour",
        "too grey",
    );
    // a pinker magenta than the main ball's: could be taken for it
    expect_key(
        &edit(line, "finger_colour = [235, 50, 190]"),
        "marker.finger_colour",
        "too close to marker.colour",
    );
    // the radius alone, without a colour
    let no_colour = DEFAULT_CELL_TOML
        .lines()
        .filter(|l| !l.starts_with("finger_colour"))
        .collect::<Vec<_>>()
        .join("\n");
    expect_key(
        &no_colour,
        "marker.finger_radius_cm",
        "finger_colour is not",
    );
    // both left out: no finger marker
    let none = no_colour
        .lines()
        .filter(|l| !l.starts_with("finger_radius_cm"))
        .collect::<Vec<_>>()
        .join("\n");
    assert_eq!(load(&none).unwrap().marker.finger, None);
    let f = CellConfig::default_cell().unwrap().marker.finger.unwrap();
    assert_eq!(f.colour, [30, 200, 230]);
    assert!((f.radius_cm - 0.5).abs() < 1e-12);
}

#[test]
fn place_spot_off_the_table_is_refused() {
    expect_key(
        &edit("[place]\nx_cm = 4.0", "[place]\nx_cm = 400.0"),
        "place.x_cm",
        "the place spot is off the table (workspace.x_cm is 0..30 cm)",
    );
    expect_key(
        &edit("y_cm = 4.0\n", "y_cm = -2.0\n"),
        "place.y_cm",
        "off the table",
    );
}

#[test]
fn place_spot_out_of_the_arms_reach_is_refused() {
    // on the table, but 28 cm from the base: beyond the arm, straight down or relaxed
    let text = edit(
        "[place]\nx_cm = 4.0\ny_cm = 4.0",
        "[place]\nx_cm = 0.0\ny_cm = 20.0",
    );
    expect_key(&text, "place", "cannot reach the place spot (0, 20) cm");
    // the shipped spot is reachable for every class
    assert!(load(DEFAULT_CELL_TOML).is_ok());
}

#[test]
fn config_check_names_the_files_as_they_will_be_opened() {
    // from another directory, the embedded default's files are the shipped ones
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .current_dir(std::env::temp_dir())
        .env_remove("PICKCELL_DATA")
        .args(["config", "check"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let cam = Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/camera.toml");
    assert!(
        text.contains(&format!("camera {},", cam.display())),
        "{text}"
    );
}

#[test]
fn the_base_same_side_turn_is_optional_and_bounded() {
    let shipped = CellConfig::default_cell().unwrap();
    assert_eq!(shipped.cycle.base_same_side_deg, 0.0);
    let line = "base_same_side_deg = 0.0";
    // left out of a cell file: off
    let text = edit(line, "");
    assert!(!text.contains("base_same_side_deg"));
    assert_eq!(load(&text).unwrap().cycle.base_same_side_deg, 0.0);
    let on = edit(line, "base_same_side_deg = 4.0");
    assert_eq!(load(&on).unwrap().cycle.base_same_side_deg, 4.0);
    expect_key(
        &edit(line, "base_same_side_deg = 45.0"),
        "cell.base_same_side_deg",
        "",
    );
}

#[test]
fn the_refinements_rejection_bound_is_optional_and_bounded() {
    let shipped = CellConfig::default_cell().unwrap();
    assert_eq!(shipped.localizer.refine_reject_below, 0.5);
    let line = shipped_line("refine_reject_below");
    // left out of a cell file: nothing is rejected
    assert_eq!(
        load(&edit(&line, ""))
            .unwrap()
            .localizer
            .refine_reject_below,
        0.0
    );
    // above the refinement's own bound (0.8) it would reject parts the
    // refinement keeps at the network's pose
    for bad in ["0.9", "-0.1", "nan"] {
        expect_key(
            &edit(&line, &format!("refine_reject_below = {bad}")),
            "localizer.refine_reject_below",
            "",
        );
    }
}

#[test]
fn refining_from_one_end_is_shipped_on_and_off_when_left_out() {
    let shipped = CellConfig::default_cell().unwrap();
    assert!(shipped.localizer.refine_from_end);
    let line = shipped_line("refine_from_end");
    assert!(!load(&edit(&line, "")).unwrap().localizer.refine_from_end);
    assert!(
        !load(&edit(&line, "refine_from_end = false"))
            .unwrap()
            .localizer
            .refine_from_end
    );
    expect_key(
        &edit(&line, "refine_from_end = 1"),
        "localizer.refine_from_end",
        "invalid type",
    );
}

#[test]
fn the_refinements_bounds_are_optional_and_bounded() {
    let shipped = CellConfig::default_cell().unwrap();
    // the default cell leaves them to vision::refine's constants
    assert_eq!(shipped.localizer.refine_max_shift_px, None);
    assert_eq!(shipped.localizer.refine_max_turn_deg, None);
    let line = shipped_line("refine_reject_below");
    let tight = load(&edit(
        &line,
        &format!("{line}\nrefine_max_shift_px = 1.0\nrefine_max_turn_deg = 2.0"),
    ))
    .unwrap();
    assert_eq!(tight.localizer.refine_max_shift_px, Some(1.0));
    assert_eq!(tight.localizer.refine_max_turn_deg, Some(2.0));
    for (key, bad) in [
        ("refine_max_shift_px", "0"),
        ("refine_max_shift_px", "nan"),
        ("refine_max_turn_deg", "-2"),
        ("refine_max_turn_deg", "90"),
    ] {
        expect_key(
            &edit(&line, &format!("{line}\n{key} = {bad}")),
            &format!("localizer.{key}"),
            "",
        );
    }
}

#[test]
fn the_lone_circle_search_is_optional_and_bounded() {
    // shipped on, at the bound chosen on the validation tables
    assert_eq!(
        CellConfig::default_cell().unwrap().localizer.lone_circles,
        Some(0.6)
    );
    let line = shipped_line("refine_reject_below");
    // without the line, lone circles are dropped as before
    let base: String = DEFAULT_CELL_TOML
        .lines()
        .filter(|l| !l.starts_with("lone_circles ="))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(load(&base).unwrap().localizer.lone_circles, None);
    let with = |v: &str| base.replacen(&line, &format!("{line}\nlone_circles = {v}"), 1);
    assert_eq!(
        load(&with("0.3")).unwrap().localizer.lone_circles,
        Some(0.3)
    );
    for bad in ["0", "1.5", "nan"] {
        expect_key(&with(bad), "localizer.lone_circles", "");
    }
    expect_key(&with("\"yes\""), "localizer.lone_circles", "invalid type");
}

/// The default cell's line that sets `key`.
fn shipped_line(key: &str) -> String {
    DEFAULT_CELL_TOML
        .lines()
        .find(|l| l.starts_with(&format!("{key} =")))
        .unwrap_or_else(|| panic!("no {key} in the default cell"))
        .to_string()
}
