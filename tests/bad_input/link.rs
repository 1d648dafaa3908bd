//! Bad input to the commands that talk to a device: `status`, `jog`,
//! `reset`, `sim-device`. A jog longer than the device takes is refused
//! before the MOVE is sent; a latched device is refused, and `reset` clears it.

use std::path::Path;

use super::{Case, Device};

fn a_plain_file(dir: &Path) {
    std::fs::write(dir.join("not-a-link"), "keep me\n").unwrap();
}

pub fn cases() -> Vec<Case> {
    vec![
        Case::new(
            "jog an unknown joint",
            &["jog", "--port", "{port}", "knee", "5"],
            1,
            "unknown joint `knee`",
        )
        .device(Device::Sim),
        Case::new(
            "jog longer than the config's limit",
            &["jog", "--port", "{port}", "base", "--ms", "100000"],
            1,
            "longer than motors.max_move_ms",
        )
        .device(Device::Sim),
        Case::new(
            "jog longer than the firmware's limit",
            &["jog", "--port", "{port}", "base", "--ms", "-10001"],
            1,
            "nothing sent",
        )
        .device(Device::Firmware),
        Case::new(
            "jog for 0 ms",
            &["jog", "--port", "{port}", "base", "--ms", "0"],
            1,
            "must not be 0",
        )
        .device(Device::Sim),
        Case::new(
            "jog by NaN degrees",
            &["jog", "--port", "{port}", "base", "nan"],
            1,
            "non-zero number",
        )
        .device(Device::Sim),
        Case::new(
            "jog by zero degrees",
            &["jog", "--port", "{port}", "elbow", "0"],
            1,
            "non-zero number",
        )
        .device(Device::Sim),
        Case::new(
            "jog further than one move can go",
            &["jog", "--port", "{port}", "base", "720"],
            1,
            "jog in smaller steps",
        )
        .device(Device::Sim),
        Case::new(
            "jog with neither an amount nor --ms",
            &["jog", "--port", "{port}", "base"],
            2,
            "required",
        )
        .device(Device::Sim),
        Case::new(
            "jog with both an amount and --ms",
            &["jog", "--port", "{port}", "base", "5", "--ms", "100"],
            2,
            "cannot be used with",
        )
        .device(Device::Sim),
        Case::new(
            "jog a device latched in ESTOP",
            &["jog", "--port", "{port}", "wrist", "5"],
            1,
            "latched in emergency stop",
        )
        .device(Device::SimEstop),
        Case::new(
            "jog a port that does not exist",
            &["jog", "--port", "{tmp}/ttyNONE", "base", "5"],
            1,
            "ttyNONE",
        ),
        Case::new(
            "status of a port that does not exist",
            &["status", "--port", "{tmp}/ttyNONE"],
            1,
            "ttyNONE",
        ),
        Case::new(
            "status of a file that is not a port",
            &["status", "--port", "Cargo.toml"],
            1,
            "Cargo.toml",
        ),
        Case::new(
            "status with LED 2",
            &["status", "--port", "{port}", "--led", "2"],
            1,
            "--led must be 0 or 1",
        )
        .device(Device::Sim),
        Case::new(
            "status says a latched device is in ESTOP",
            &["status", "--port", "{port}"],
            0,
            "ESTOP",
        )
        .device(Device::SimEstop),
        Case::new(
            "reset clears a latched e-stop and says the pose is unknown",
            &["reset", "--port", "{port}"],
            0,
            "the arm's pose is now unknown",
        )
        .device(Device::SimEstop),
        Case::new(
            "reset says what state the device was in",
            &["reset", "--port", "{port}"],
            0,
            "was ESTOP",
        )
        .device(Device::SimEstop),
        Case::new(
            "reset of an idle device",
            &["reset", "--port", "{port}"],
            0,
            "was IDLE",
        )
        .device(Device::Sim),
        Case::new(
            "reset of a port that does not exist",
            &["reset", "--port", "{tmp}/ttyNONE"],
            1,
            "ttyNONE",
        ),
        Case::new(
            "sim-device at speed 1000",
            &["sim-device", "--speed", "1000"],
            2,
            "at most 100",
        ),
        Case::new(
            "sim-device at a negative speed",
            &["sim-device", "--speed", "-2"],
            2,
            "positive number",
        ),
        Case::new(
            "sim-device --link over a file that is not a link",
            &["sim-device", "--link", "{tmp}/not-a-link"],
            1,
            "not a symbolic link",
        )
        .setup(a_plain_file)
        .untouched(&["not-a-link"]),
    ]
}
