//! The twin's physics does not depend on the simulation speed (issue 15:
//! `--speed` above about 100 spoiled the dry run): the same MOVE gives the
//! same true pose whether the device thread integrates it in 2 ms wall
//! steps at speed 1 or in one wake-up at speed 200.

#![cfg(feature = "sim")]

use pickcell::config::CellConfig;
use pickcell::link::protocol::{Request, encode_request};
use pickcell::sim::device::{DeviceConfig, SimDevice, new_cell};

/// Run `cmd` on a fresh twin (seed 7) at `speed`, waking the device every
/// `wake_ms` of wall time until the move is over; the true joints after.
fn true_pose_after(cmd: [i32; 5], speed: f64, wake_ms: u64) -> [f64; 5] {
    let cfg = CellConfig::default_cell().unwrap();
    let cell = new_cell(&cfg, 7);
    let mut dev = SimDevice::new(cell.clone(), DeviceConfig::from_cell(&cfg, speed), 0);
    dev.receive(&encode_request(1, &Request::Hello), 0);
    dev.receive(&encode_request(2, &Request::Move(cmd)), 0);
    let longest = cmd.iter().map(|m| m.unsigned_abs()).max().unwrap_or(0);
    let wall_end = (f64::from(longest) / speed).ceil() as u64 + 10;
    let mut t = 0;
    while t < wall_end {
        t += wake_ms;
        // the host's PING keeps the watchdog quiet at the slow speed
        dev.receive(&encode_request((3 + t % 200) as u8, &Request::Ping), t);
        dev.poll(t);
    }
    let out = String::from_utf8_lossy(&dev.take_output()).into_owned();
    assert!(out.contains("DONE 2"), "the move ended: {out}");
    let j = cell.lock().unwrap().true_joints();
    j.to_array()
}

#[test]
fn a_move_ends_in_the_same_true_pose_at_every_speed() {
    // every motor at once, long enough for the battery sag and the
    // joints' order within one integration step to matter
    let cmd = [2500, -1800, 1500, -1200, 800];
    let slow = true_pose_after(cmd, 1.0, 2);
    for (speed, wake) in [(20.0, 2), (200.0, 10), (1000.0, 50)] {
        let fast = true_pose_after(cmd, speed, wake);
        for i in 0..5 {
            assert!(
                (fast[i] - slow[i]).abs() < 1e-4,
                "joint {i}: {} at speed {speed} against {} at speed 1",
                fast[i],
                slow[i]
            );
        }
    }
}
