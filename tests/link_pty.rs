//! The pty path, as in a dry run: `pickcell sim-device` started as a
//! process, and `ArmLink` driving it over the real serial code
//! (`serialport` on the pseudo-terminal, wall clock). Also the in-process
//! variant, `sim::device::spawn_pty`, that the dry run uses.

#![cfg(feature = "sim")]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

use pickcell::config::CellConfig;
use pickcell::link::client::{ArmLink, LinkError, LinkOptions};
use pickcell::link::clock::SystemClock;
use pickcell::link::protocol::{DeviceState, DoneReason};
use pickcell::link::transport::{TransportError, open_serial};

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The config's link settings, with generous response timeouts: these
/// tests run on wall time on a loaded CI machine (two processes, a pty).
fn opts() -> LinkOptions {
    LinkOptions {
        response_timeout_ms: 250,
        retries: 8,
        ..LinkOptions::from_config(&CellConfig::default_cell().unwrap().serial)
    }
}

#[test]
fn sim_device_process_is_driven_over_the_real_serial_code() {
    let dir = tempfile::tempdir().unwrap();
    let link_path = dir.path().join("sim-tty");
    let mut child = Kill(
        Command::new(env!("CARGO_BIN_EXE_pickcell"))
            .args(["sim-device", "--seed", "3", "--speed", "4", "--link"])
            .arg(&link_path)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start pickcell sim-device"),
    );
    let mut out = BufReader::new(child.0.stdout.take().unwrap());
    let mut first = String::new();
    out.read_line(&mut first).unwrap();
    let pty = first.trim().to_string();
    assert!(pty.starts_with("/dev/pts/"), "first line: {first:?}");
    assert_eq!(
        std::fs::read_link(&link_path).unwrap().to_str(),
        Some(&*pty)
    );

    let port = link_path.to_str().unwrap().to_string();
    let tty = open_serial(&port, 115_200, 2).unwrap();
    // a second opener is refused while we hold it
    match open_serial(&port, 115_200, 2) {
        Err(TransportError::Busy { port: p }) => assert_eq!(p, port),
        other => panic!("expected busy, got {:?}", other.map(|_| ())),
    }
    let mut l = ArmLink::new(tty, SystemClock::new(), port.clone(), opts());
    let info = l.hello().unwrap();
    assert_eq!(info.protocol, 1);
    assert_eq!(l.status().unwrap().state, DeviceState::Idle);
    l.led(true).unwrap();
    let before = l.sim_pose().unwrap();
    // 800 ms of base at speed 4: 200 ms of wall time
    let out = l.move_and_wait([800, 0, 0, 0, 0]).unwrap();
    assert_eq!(out.why, DoneReason::Ok);
    assert_eq!(out.actual_ms, [800, 0, 0, 0, 0]);
    let after = l.sim_pose().unwrap();
    let d_deg = (after.joints_mdeg[0] - before.joints_mdeg[0]) as f64 / 1000.0;
    assert!(d_deg > 5.0 && d_deg < 10.0, "base moved {d_deg} deg");
    assert_eq!(l.sim_count().unwrap().moves, 1);

    // STOP a long move, then the e-stop byte, then RESET
    let t = l.start_move([0, 0, 0, 4000, 0]).unwrap();
    l.stop().unwrap();
    assert_eq!(l.wait_move(t).unwrap().why, DoneReason::Stopped);
    let t = l.start_move([0, 0, 0, -4000, 0]).unwrap();
    l.estop().unwrap();
    assert_eq!(l.wait_move(t).unwrap().why, DoneReason::Estop);
    assert!(matches!(
        l.move_and_wait([10, 0, 0, 0, 0]),
        Err(LinkError::Estop { .. })
    ));
    l.reset().unwrap();
    assert_eq!(
        l.move_and_wait([10, 0, 0, 0, 0]).unwrap().why,
        DoneReason::Ok
    );
}

#[test]
fn spawn_pty_serves_in_process_and_shares_the_twin() {
    let cfg = CellConfig::default_cell().unwrap();
    let h = pickcell::sim::device::spawn_pty(&cfg, 5, 5.0).unwrap();
    let port = h.path.to_str().unwrap().to_string();
    let tty = open_serial(&port, 115_200, 2).unwrap();
    let mut l = ArmLink::new(tty, SystemClock::new(), port, opts());
    l.hello().unwrap();
    let before = h.cell.lock().unwrap().true_joints();
    let out = l.move_and_wait([0, 1000, 0, 0, 0]).unwrap();
    assert_eq!(out.actual_ms, [0, 1000, 0, 0, 0]);
    let after = h.cell.lock().unwrap().true_joints();
    let d = (after.shoulder_rad - before.shoulder_rad).to_degrees();
    // about (1000 - lag) ms at about 10 deg/s up
    assert!(d > 6.0 && d < 10.5, "shoulder moved {d} deg");
    drop(l);
    h.stop();
}

/// Raw lines over the pty, as from a serial terminal: NAKs, and the
/// watchdog when the host goes silent mid-move (wall time, about 0.6 s).
#[test]
fn raw_terminal_session_over_the_pty_naks_and_watchdog() {
    use pickcell::link::protocol::{self, Request};
    use std::io::{Read, Write};
    let cfg = CellConfig::default_cell().unwrap();
    let h = pickcell::sim::device::spawn_pty(&cfg, 6, 1.0).unwrap();
    let mut tty = open_serial(h.path.to_str().unwrap(), 115_200, 20).unwrap();
    let mut got = String::new();
    let read_until = |tty: &mut serialport::TTYPort, needle: &str, got: &mut String| {
        let t0 = std::time::Instant::now();
        let mut buf = [0u8; 256];
        while !got.contains(needle) && t0.elapsed().as_secs() < 10 {
            if let Ok(n) = tty.read(&mut buf) {
                got.push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        }
        assert!(got.contains(needle), "no {needle:?} in {got:?}");
    };
    tty.write_all(&protocol::encode_request(1, &Request::Hello))
        .unwrap();
    read_until(&mut tty, "@1 OK PICKCELL 1 ", &mut got);
    tty.write_all(b"@2 PING*0000\r\n").unwrap();
    read_until(&mut tty, "! NAK 1 CRC", &mut got);
    tty.write_all(&[b'Z'; 150]).unwrap();
    tty.write_all(b"\n").unwrap();
    read_until(&mut tty, "! NAK 8 TOOLONG", &mut got);
    tty.write_all(&protocol::encode_request(
        3,
        &Request::Move([0, 0, 0, 5000, 0]),
    ))
    .unwrap();
    read_until(&mut tty, "@3 OK", &mut got);
    // silence: the device stops the move by itself
    read_until(&mut tty, "! FAULT WATCHDOG", &mut got);
    read_until(&mut tty, "! DONE 3 ", &mut got);
    assert!(got.contains(" WATCHDOG*"), "{got}");
    tty.write_all(&protocol::encode_request(
        4,
        &Request::Move([10, 0, 0, 0, 0]),
    ))
    .unwrap();
    read_until(&mut tty, "@4 ERR 7 FAULT", &mut got);
}
