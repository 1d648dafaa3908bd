//! Bad input to the cell's commands: `dry-run`, `pick`, `repeatability`,
//! `calibrate motors`. The pose must be confirmed by an explicit answer at
//! a terminal (or `--home-confirmed`) before any motion; a simulator-only
//! probe, a latched device or a report folder that cannot be written are
//! refused before the first MOVE.

use super::{Case, Device, Input};

/// A picture standing in for the camera (pick reads it only after the checks).
const SCENE: &str = "docs/sim_camera_scene.png";

pub fn cases() -> Vec<Case> {
    vec![
        // confirmations of the home pose
        Case::new(
            "pick with end of input instead of a confirmation",
            &["pick", "--port", "{port}", "--camera", SCENE],
            1,
            "not a terminal",
        )
        .device(Device::Sim),
        Case::new(
            "pick with a piped Enter instead of a confirmation",
            &["pick", "--port", "{port}", "--camera", SCENE],
            1,
            "not a terminal",
        )
        .device(Device::Sim)
        .input(Input::Text("\n")),
        Case::new(
            "repeatability on a port, confirmed by Enter at a terminal (control)",
            &[
                "repeatability",
                "--port",
                "{port}",
                "--probe",
                "pose",
                "--iterations",
                "1",
            ],
            0,
            "mean error",
        )
        .device(Device::Sim)
        .input(Input::Terminal("\n"))
        .moves(),
        Case::new(
            "repeatability on a port, answered no at a terminal",
            &[
                "repeatability",
                "--port",
                "{port}",
                "--probe",
                "pose",
                "--iterations",
                "1",
            ],
            1,
            "not confirmed (answer `n`)",
        )
        .device(Device::Sim)
        .input(Input::Terminal("n\n")),
        Case::new(
            "repeatability on a port without a confirmation",
            &["repeatability", "--port", "{port}", "--probe", "pose"],
            1,
            "not a terminal",
        )
        .device(Device::Sim),
        Case::new(
            "calibrate motors on a port without a confirmation",
            &[
                "calibrate",
                "motors",
                "--port",
                "{port}",
                "--probe",
                "pose",
                "--out",
                "{tmp}/m.toml",
            ],
            1,
            "not a terminal",
        )
        .device(Device::Sim)
        .untouched(&["m.toml"]),
        Case::new(
            "calibrate motors --check cannot re-home between phases without a terminal",
            &[
                "calibrate",
                "motors",
                "--port",
                "{port}",
                "--probe",
                "pose",
                "--home-confirmed",
                "--check",
                "--out",
                "{tmp}/m.toml",
            ],
            1,
            "between the phases",
        )
        .device(Device::Sim)
        .untouched(&["m.toml"]),
        Case::new(
            "repeatability with the operator probe and no terminal",
            &[
                "repeatability",
                "--sim",
                "--probe",
                "operator",
                "--iterations",
                "2",
            ],
            1,
            "not one; nothing moved",
        ),
        Case::new(
            "repeatability --closed-loop judged by the marker that corrects it, on a port",
            &[
                "repeatability",
                "--port",
                "{port}",
                "--closed-loop",
                "--probe",
                "marker",
                "--home-confirmed",
            ],
            1,
            "cannot also judge it",
        )
        .device(Device::Sim),
        // simulator-only probes on a real device
        Case::new(
            "repeatability --probe pose on the firmware",
            &[
                "repeatability",
                "--port",
                "{port}",
                "--probe",
                "pose",
                "--iterations",
                "2",
                "--home-confirmed",
            ],
            1,
            "not the simulator",
        )
        .device(Device::Firmware),
        Case::new(
            "calibrate motors --probe pose on the firmware",
            &[
                "calibrate",
                "motors",
                "--port",
                "{port}",
                "--probe",
                "pose",
                "--home-confirmed",
                "--out",
                "{tmp}/m.toml",
            ],
            1,
            "not the simulator",
        )
        .device(Device::Firmware)
        .untouched(&["m.toml"]),
        // a device already latched
        Case::new(
            "pick with a network camera that is not there",
            &[
                "pick",
                "--port",
                "{port}",
                "--camera",
                "http://127.0.0.1:9/frame.jpg",
                "--home-confirmed",
            ],
            1,
            "http://127.0.0.1:9/frame.jpg",
        )
        .device(Device::Sim),
        Case::new(
            "pick on a device latched in ESTOP",
            &[
                "pick",
                "--port",
                "{port}",
                "--camera",
                SCENE,
                "--home-confirmed",
            ],
            1,
            "latched in emergency stop",
        )
        .device(Device::SimEstop),
        Case::new(
            "repeatability on a device latched in ESTOP",
            &[
                "repeatability",
                "--port",
                "{port}",
                "--probe",
                "pose",
                "--home-confirmed",
            ],
            1,
            "pickcell reset --port",
        )
        .device(Device::SimEstop),
        // numbers
        Case::new(
            "dry-run with a negative cycle count",
            &["dry-run", "--cycles", "-1"],
            2,
            "a count cannot be negative, got -1",
        ),
        Case::new(
            "dry-run on an unknown surface",
            &["dry-run", "--surface", "marble", "--report", "{tmp}/r"],
            1,
            "--surface `marble`: not a surface name",
        )
        .untouched(&["r"]),
        Case::new(
            "dry-run with negative distractors",
            &["dry-run", "--distractors", "-2"],
            2,
            "a count cannot be negative, got -2",
        ),
        Case::new(
            "dry-run with zero cycles",
            &["dry-run", "--cycles", "0"],
            2,
            "must be at least 1",
        ),
        Case::new(
            "dry-run with a cycle count that is not a number",
            &["dry-run", "--cycles", "three"],
            2,
            "not a whole number",
        ),
        Case::new(
            "dry-run with a negative speed",
            &["dry-run", "--speed", "-1"],
            2,
            "positive number",
        ),
        Case::new(
            "dry-run with speed NaN",
            &["dry-run", "--speed", "nan"],
            2,
            "positive number",
        ),
        Case::new(
            "dry-run at speed 1000",
            &["dry-run", "--speed", "1000"],
            2,
            "at most 100",
        ),
        Case::new(
            "dry-run at speed 1e9",
            &["dry-run", "--speed", "1e9"],
            2,
            "at most 100",
        ),
        Case::new(
            "dry-run with no objects",
            &["dry-run", "--objects", "0"],
            2,
            "must be at least 1",
        ),
        Case::new(
            "dry-run with an unknown localizer",
            &["dry-run", "--localizer", "yolo"],
            2,
            "invalid value",
        ),
        Case::new(
            "dry-run with an unknown class",
            &["dry-run", "--classes", "battery,anvil"],
            1,
            "no class `anvil`",
        ),
        Case::new(
            "dry-run with a missing motor model",
            &["dry-run", "--motors", "{tmp}/none.toml"],
            1,
            "none.toml",
        ),
        Case::new(
            "dry-run --motor-probe without --calibrate-motors",
            &["dry-run", "--motor-probe", "pose"],
            2,
            "--calibrate-motors",
        ),
        Case::new(
            "pick with a negative cycle count",
            &["pick", "--cycles", "-1"],
            2,
            "a count cannot be negative, got -1",
        ),
        Case::new(
            "pick with an unknown localizer",
            &["pick", "--localizer", "yolo"],
            2,
            "invalid value",
        ),
        Case::new(
            "pick on a port that does not exist",
            &[
                "pick",
                "--port",
                "{tmp}/ttyNONE",
                "--camera",
                SCENE,
                "--home-confirmed",
            ],
            1,
            "ttyNONE",
        ),
        Case::new(
            "pick with a missing camera picture",
            &[
                "pick",
                "--port",
                "{tmp}/ttyNONE",
                "--camera",
                "{tmp}/none.png",
                "--home-confirmed",
            ],
            1,
            "none.png",
        ),
        Case::new(
            "pick with a missing motor model",
            &["pick", "--motors", "{tmp}/none.toml", "--home-confirmed"],
            1,
            "none.toml",
        ),
        Case::new(
            "repeatability with zero iterations",
            &["repeatability", "--sim", "--iterations", "0"],
            2,
            "must be at least 1",
        ),
        Case::new(
            "repeatability with negative iterations",
            &["repeatability", "--sim", "--iterations", "-3"],
            2,
            "a count cannot be negative, got -3",
        ),
        Case::new(
            "repeatability with a NaN target",
            &["repeatability", "--sim", "--target", "13,nan"],
            2,
            "not a finite position",
        ),
        Case::new(
            "repeatability with a target of one number",
            &["repeatability", "--sim", "--target", "13"],
            2,
            "is not X,Y",
        ),
        Case::new(
            "repeatability with a negative target",
            &[
                "repeatability",
                "--sim",
                "--target",
                "-13,10",
                "--iterations",
                "1",
            ],
            1,
            "-13",
        ),
        Case::new(
            "repeatability with an infinite height",
            &["repeatability", "--sim", "--z", "inf"],
            2,
            "finite",
        ),
        Case::new(
            "repeatability --sim at speed 500",
            &["repeatability", "--sim", "--speed", "500"],
            2,
            "at most 100",
        ),
        Case::new(
            "repeatability --port and --sim together",
            &["repeatability", "--sim", "--port", "/dev/null"],
            2,
            "cannot be used with",
        ),
        // work lost
        Case::new(
            "dry-run with a report folder that cannot be made",
            &["dry-run", "--cycles", "1", "--report", "/dev/null/x"],
            1,
            "/dev/null/x: cannot create",
        ),
        Case::new(
            "repeatability with a report folder that cannot be made",
            &[
                "repeatability",
                "--sim",
                "--iterations",
                "1",
                "--report",
                "/dev/null/x",
            ],
            1,
            "/dev/null/x: cannot create",
        ),
        Case::new(
            "calibrate motors without --port or --sim",
            &["calibrate", "motors"],
            1,
            "give --port PATH",
        ),
        Case::new(
            "calibrate motors with the operator probe",
            &[
                "calibrate",
                "motors",
                "--sim",
                "--probe",
                "operator",
                "--out",
                "{tmp}/m.toml",
            ],
            1,
            "--probe operator",
        )
        .untouched(&["m.toml"]),
    ]
}
