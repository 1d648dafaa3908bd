//! The `ArmLink` client against the simulated device, in one thread on a
//! virtual clock (no sleeping): delivery through a faulty link, watchdog,
//! e-stop, BUSY, RANGE, STOP, reconnect, and a device reset mid-move.

#![cfg(feature = "sim")]

use std::sync::{Arc, Mutex};

use pickcell::config::CellConfig;
use pickcell::link::client::{ArmLink, LinkError, LinkOptions};
use pickcell::link::clock::{Clock, VirtualClock};
use pickcell::link::protocol::{self, DeviceState, DoneReason, ErrorCode, Event, Request};
use pickcell::link::transport::{FaultConfig, FaultyTransport};
use pickcell::sim::device::{SimDevice, SimPort};

use rand::{Rng, SeedableRng};

fn cfg() -> CellConfig {
    CellConfig::default_cell().expect("default config")
}

mod common;

fn device(clock: &VirtualClock, seed: u64, speed: f64) -> Arc<Mutex<SimDevice>> {
    common::twin(&cfg(), clock, seed, speed).1
}

type Link = common::SimLink;

fn link(dev: &Arc<Mutex<SimDevice>>, clock: &VirtualClock) -> Link {
    common::link(dev, clock)
}

#[test]
fn hello_reports_the_device_and_checks_the_version() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 1, 1.0);
    let mut l = link(&dev, &clock);
    // before HELLO nothing else may be sent
    assert!(matches!(l.status(), Err(LinkError::NotConnected { .. })));
    let info = l.hello().unwrap();
    assert_eq!(info.protocol, 1);
    assert_eq!(info.max_ms, 10_000);
    assert_eq!(info.watchdog_ms, 500);
    assert_eq!(info.fw_version, "sim-0.1.0");
    let st = l.status().unwrap();
    assert_eq!(st.state, DeviceState::Idle);
}

#[test]
fn a_move_runs_its_ms_and_moves_the_true_joints() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 2, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    let before = dev.lock().unwrap().cell().lock().unwrap().true_joints();
    let t0 = clock.now_ms();
    let out = l.move_and_wait([1200, -800, 0, 300, 0]).unwrap();
    let took = clock.now_ms() - t0;
    assert_eq!(out.actual_ms, [1200, -800, 0, 300, 0]);
    assert_eq!(out.why, DoneReason::Ok);
    assert!(!out.inferred);
    assert!(
        (1200..1400).contains(&took),
        "took {took} ms of virtual time"
    );
    // heartbeats: the move took 1.2 s, watchdog 500 ms -> a PING every 125 ms
    assert!(l.stats().heartbeats >= 8, "{:?}", l.stats());
    let after = dev.lock().unwrap().cell().lock().unwrap().true_joints();
    // base ran + (counter-clockwise) about (1200 - lag) ms at about 12 deg/s
    let d_base = (after.base_rad - before.base_rad).to_degrees();
    assert!(d_base > 8.0 && d_base < 14.5, "base moved {d_base} deg");
    let d_sh = (after.shoulder_rad - before.shoulder_rad).to_degrees();
    assert!(d_sh < -8.0 && d_sh > -17.0, "shoulder moved {d_sh} deg");
    assert_eq!(after.elbow_rad, before.elbow_rad);
    let pose = l.sim_pose().unwrap();
    assert!(
        (pose.joints().base_rad - after.base_rad).abs() < 1e-4,
        "{pose:?}"
    );
    let tip = dev
        .lock()
        .unwrap()
        .cell()
        .lock()
        .unwrap()
        .arm
        .tip_table_cm();
    for k in 0..3 {
        assert!(
            (pose.tip_cm()[k] - tip[k]).abs() < 1e-3,
            "{pose:?} vs {tip:?}"
        );
    }
}

#[test]
fn speed_scales_motion_time_only() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 3, 10.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    let t0 = clock.now_ms();
    let out = l.move_and_wait([0, 0, 0, 3000, 0]).unwrap();
    assert_eq!(out.actual_ms, [0, 0, 0, 3000, 0]);
    let took = clock.now_ms() - t0;
    assert!(
        (300..450).contains(&took),
        "took {took} ms wall at speed 10"
    );
}

/// The delivery test: 1000 MOVEs through a link that corrupts 1 % of
/// the bytes and drops 1 % of the lines, both ways. The simulator counts
/// every MOVE it executes: each is executed exactly once, none twice, none
/// lost.
#[test]
fn thousand_moves_through_a_faulty_link_each_run_exactly_once() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 4, 1.0);
    let faults = FaultConfig {
        corrupt_p: 0.01,
        drop_line_q: 0.01,
        spare_estop: true,
        seed: 99,
        ..FaultConfig::default()
    };
    let port = FaultyTransport::new(
        SimPort::new(dev.clone(), clock.clone()),
        faults,
        Arc::new(clock.clone()),
    );
    // With 1 % of the bytes corrupted a MOVE line and its answer fail about
    // a third of the time, so PROTOCOL.md's default of 5 retransmissions
    // gives a link fault every few hundred requests (0.35^6); this link
    // allows 12 (0.35^13, about 1e-6).
    let opts = LinkOptions {
        retries: 12,
        ..LinkOptions::default()
    };
    let mut l = ArmLink::new(port, clock.clone(), "faulty-sim", opts);
    let mut tries = 0;
    loop {
        tries += 1;
        match l.hello() {
            Ok(_) => break,
            Err(e) if tries < 5 => eprintln!("hello retry: {e}"),
            Err(e) => panic!("{e}"),
        }
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let mut dir = 1;
    let mut sent = Vec::new();
    for _ in 0..1000 {
        // small back-and-forth moves of the wrist and gripper, inside the stops
        dir = -dir;
        let cmd = [
            0,
            0,
            0,
            dir * rng.gen_range(20..120),
            -dir * rng.gen_range(20..80),
        ];
        let t = l.start_move(cmd).expect("every move is accepted");
        sent.push(t.seq);
        let out = l.wait_move(t).expect("every move completes");
        assert_eq!(out.why, DoneReason::Ok);
        assert_eq!(out.actual_ms, cmd);
    }
    let d = dev.lock().unwrap();
    let c = d.counters();
    let stats = l.stats();
    let fstats = l.transport().stats();
    eprintln!("device {c:?}\nlink {stats:?}\nfaults {fstats:?}");
    assert_eq!(c.moves, 1000, "moves executed by the simulator");
    // exactly once, in order: the seqs the device executed are those of the
    // 1000 MOVEs the host sent, none repeated (a retransmission run again)
    assert_eq!(d.executed_moves(), &sent[..]);
    // the faults really happened and were recovered from
    assert!(fstats.corrupted > 100, "{fstats:?}");
    assert!(fstats.dropped_lines > 20, "{fstats:?}");
    assert!(stats.retransmissions > 20, "{stats:?}");
    assert!(c.retransmissions > 0, "{c:?}");
    assert!(c.naks > 0, "{c:?}");
}

#[test]
fn watchdog_stops_a_move_when_the_host_goes_silent() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 6, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    let t = l.start_move([3000, 0, 0, 0, 0]).unwrap();
    // the host goes silent: no PING for 700 ms
    clock.advance(700);
    let out = l.wait_move(t).unwrap();
    assert_eq!(out.why, DoneReason::Watchdog);
    // it tripped 500 ms after the last request (the MOVE), within a tick
    assert!(
        (out.actual_ms[0] - 500).abs() <= 2,
        "ran {:?}",
        out.actual_ms
    );
    assert_eq!(l.fault(), Some("WATCHDOG"));
    assert!(
        l.take_events()
            .iter()
            .any(|e| *e == Event::Fault("WATCHDOG".into()))
    );
    assert!(matches!(
        l.move_and_wait([100, 0, 0, 0, 0]),
        Err(LinkError::Fault { .. })
    ));
    assert_eq!(l.status().unwrap().state, DeviceState::Fault);
    l.reset().unwrap();
    assert_eq!(
        l.move_and_wait([100, 0, 0, 0, 0]).unwrap().why,
        DoneReason::Ok
    );
}

#[test]
fn heartbeat_keeps_a_long_move_alive() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 7, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    let out = l.move_and_wait([0, 0, -9000, 0, 0]).unwrap();
    assert_eq!(out.why, DoneReason::Ok);
    assert_eq!(out.actual_ms, [0, 0, -9000, 0, 0]);
}

#[test]
fn estop_byte_stops_at_once_and_latches_until_reset() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 8, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    let t = l.start_move([2000, 2000, 0, 0, 0]).unwrap();
    clock.advance(300);
    l.estop().unwrap();
    assert!(l.estop_latched());
    let out = l.wait_move(t).unwrap();
    assert_eq!(out.why, DoneReason::Estop);
    assert!(
        (out.actual_ms[0] - 300).abs() <= 2,
        "ran {:?}",
        out.actual_ms
    );
    assert_eq!(dev.lock().unwrap().state(), DeviceState::Estop);
    assert!(matches!(
        l.move_and_wait([10, 0, 0, 0, 0]),
        Err(LinkError::Estop { .. })
    ));
    l.reset().unwrap();
    assert!(!l.estop_latched());
    assert_eq!(
        l.move_and_wait([10, 0, 0, 0, 0]).unwrap().why,
        DoneReason::Ok
    );
}

#[test]
fn estop_byte_inside_a_line_discards_the_line() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 9, 1.0);
    let mut d = dev.lock().unwrap();
    d.take_output();
    let mut line = protocol::encode_request(3, &Request::Move([100, 0, 0, 0, 0]));
    line.insert(6, 0x18);
    d.receive(&line, 0);
    let out = String::from_utf8(d.take_output()).unwrap();
    assert!(out.starts_with("! ESTOP*"), "{out}");
    assert!(out.contains("! NAK 1 CRC"), "{out}");
    assert_eq!(d.counters().moves, 0);
    assert_eq!(d.state(), DeviceState::Estop);
}

#[test]
fn busy_while_moving_and_range_beyond_max() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 10, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    // host-side check, before anything is sent
    assert!(matches!(
        l.move_and_wait([0, 10_001, 0, 0, 0]),
        Err(LinkError::Range {
            motor: "shoulder",
            ..
        })
    ));
    // the device's own check
    match l.request(&Request::Move([0, 0, -20_000, 0, 0])) {
        Err(LinkError::DeviceError { code, .. }) => assert_eq!(code, ErrorCode::Range),
        other => panic!("expected RANGE, got {other:?}"),
    }
    let t = l.start_move([1000, 0, 0, 0, 0]).unwrap();
    match l.request(&Request::Move([0, 100, 0, 0, 0])) {
        Err(LinkError::DeviceError { code, .. }) => assert_eq!(code, ErrorCode::Busy),
        other => panic!("expected BUSY, got {other:?}"),
    }
    let out = l.wait_move(t).unwrap();
    assert_eq!(out.actual_ms, [1000, 0, 0, 0, 0]);
    assert_eq!(dev.lock().unwrap().counters().moves, 1);
}

#[test]
fn stop_ends_a_move_with_what_it_ran() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 11, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    let t = l.start_move([3000, -3000, 0, 0, 0]).unwrap();
    clock.advance(400);
    l.stop().unwrap();
    let out = l.wait_move(t).unwrap();
    assert_eq!(out.why, DoneReason::Stopped);
    assert!((out.actual_ms[0] - 400).abs() <= 2, "{:?}", out.actual_ms);
    assert!((out.actual_ms[1] + 400).abs() <= 2, "{:?}", out.actual_ms);
    assert_eq!(l.status().unwrap().state, DeviceState::Idle);
}

#[test]
fn reconnect_after_a_disconnect_needs_hello_and_forgets_the_position() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 12, 1.0);
    let port = FaultyTransport::new(
        SimPort::new(dev.clone(), clock.clone()),
        FaultConfig {
            disconnect_after_bytes: Some(400),
            ..FaultConfig::default()
        },
        Arc::new(clock.clone()),
    );
    let mut l = ArmLink::new(port, clock.clone(), "cut", LinkOptions::default());
    l.hello().unwrap();
    l.set_position_known();
    let err = loop {
        match l.move_and_wait([50, 0, 0, 0, 0]) {
            Ok(_) => continue,
            Err(e) => break e,
        }
    };
    assert!(matches!(err, LinkError::Io { .. }), "{err}");
    assert!(!l.position_known());
    // a new connection to the same device
    let mut l2 = link(&dev, &clock);
    assert!(matches!(
        l2.move_and_wait([50, 0, 0, 0, 0]),
        Err(LinkError::NotConnected { .. })
    ));
    assert!(!l2.position_known());
    l2.hello().unwrap();
    assert_eq!(
        l2.move_and_wait([50, 0, 0, 0, 0]).unwrap().why,
        DoneReason::Ok
    );
}

#[test]
fn boot_mid_move_is_a_device_reset() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 13, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    l.set_position_known();
    let t = l.start_move([2000, 0, 0, 0, 0]).unwrap();
    clock.advance(200);
    dev.lock().unwrap().reboot(clock.now_ms());
    match l.wait_move(t) {
        Err(LinkError::DeviceReset { .. }) => {}
        other => panic!("expected DeviceReset, got {other:?}"),
    }
    assert!(!l.position_known());
    assert!(matches!(
        l.move_and_wait([10, 0, 0, 0, 0]),
        Err(LinkError::NotConnected { .. })
    ));
    l.hello().unwrap();
    assert_eq!(
        l.move_and_wait([10, 0, 0, 0, 0]).unwrap().why,
        DoneReason::Ok
    );
}

#[test]
fn retransmitted_move_is_answered_from_memory_not_run_again() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 14, 1.0);
    let mut d = dev.lock().unwrap();
    d.receive(&protocol::encode_request(1, &Request::Hello), 0);
    let line = protocol::encode_request(2, &Request::Move([100, 0, 0, 0, 0]));
    d.take_output();
    d.receive(&line, 0);
    let first = d.take_output();
    d.receive(&line, 1);
    let again = d.take_output();
    assert_eq!(first, again);
    assert_eq!(d.counters().moves, 1);
    assert_eq!(d.counters().retransmissions, 1);
    // HELLO is never a retransmission and makes the device forget
    d.receive(&protocol::encode_request(2, &Request::Hello), 2);
    d.poll(500);
    d.take_output();
    d.receive(&line, 501);
    assert_eq!(d.counters().moves, 2);
}

#[test]
fn a_lost_done_is_inferred_from_status() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 15, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    let t = l.start_move([200, 0, 0, 0, 0]).unwrap();
    // let the move end and throw the device's DONE away
    clock.advance(250);
    {
        let mut d = dev.lock().unwrap();
        d.poll(clock.now_ms());
        let out = String::from_utf8(d.take_output()).unwrap();
        assert!(out.contains("! DONE"), "{out}");
    }
    let out = l.wait_move(t).unwrap();
    assert!(out.inferred);
    assert_eq!(out.actual_ms, [200, 0, 0, 0, 0]);
    assert_eq!(l.stats().inferred_dones, 1);
}

#[test]
fn link_fault_when_the_device_never_answers() {
    let clock = VirtualClock::new();
    let (a, _b) = pickcell::link::transport::pipe();
    let mut l = ArmLink::new(a, clock.clone(), "silent", LinkOptions::default());
    match l.hello() {
        Err(LinkError::LinkFault { retries, verb, .. }) => {
            assert_eq!(retries, 5);
            assert_eq!(verb, "HELLO");
        }
        other => panic!("expected a link fault, got {other:?}"),
    }
    // 6 sends, each waited for 50 ms + line time
    let waited = clock.now_ms();
    assert!((300..600).contains(&waited), "waited {waited} ms");
}

#[test]
fn protocol_version_mismatch_is_refused() {
    use pickcell::link::clock::SystemClock;
    use pickcell::link::protocol::{LineReader, RxItem};
    use std::io::{Read, Write};
    let (a, mut b) = pickcell::link::transport::pipe();
    b.set_read_timeout(std::time::Duration::from_millis(5));
    // a device that answers any HELLO with protocol 2
    let fake = std::thread::spawn(move || {
        let mut r = LineReader::device();
        let mut buf = [0u8; 64];
        for _ in 0..400 {
            let n = match b.read(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return,
                Err(_) => continue,
            };
            for item in r.push_all(&buf[..n]) {
                if let RxItem::Line(l) = item
                    && let Ok((seq, Request::Hello)) = protocol::decode_request(&l, 10_000)
                {
                    let f: Vec<String> = ["PICKCELL", "2", "x", "5", "10000", "500"]
                        .iter()
                        .map(|s| s.to_string())
                        .collect();
                    let _ = b.write_all(&protocol::encode_ok(seq, &f));
                }
            }
        }
    });
    let mut l = ArmLink::new(a, SystemClock::new(), "v2", LinkOptions::default());
    match l.hello() {
        Err(LinkError::ProtocolVersion {
            got: 2, want: 1, ..
        }) => {}
        other => panic!("expected a version error, got {other:?}"),
    }
    drop(l);
    fake.join().unwrap();
}

#[test]
fn a_lost_done_of_an_estopped_move_is_an_estop_error_and_forgets_the_position() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 16, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    l.set_position_known();
    let t = l.start_move([2000, 0, 0, 0, 0]).unwrap();
    clock.advance(100);
    {
        // someone hits the e-stop byte on the device side; its events are lost
        let mut d = dev.lock().unwrap();
        d.receive(&[0x18], clock.now_ms());
        d.take_output();
    }
    match l.wait_move(t) {
        Err(LinkError::Estop { .. }) => {}
        other => panic!("expected Estop, got {other:?}"),
    }
    assert!(!l.position_known());
}

/// Regression: a real Uno resets when its port opens and answers nothing
/// while its bootloader runs; `connect` keeps asking instead of failing.
#[test]
fn connect_waits_for_a_board_that_is_still_booting() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 5, 1.0);
    let port = SimPort::new(dev.clone(), clock.clone());
    // the first 1.5 s of host bytes fall into the bootloader
    let booting = FaultyTransport::new(
        port,
        FaultConfig {
            stall: Some((clock.now_ms(), 1500)),
            ..FaultConfig::default()
        },
        Arc::new(clock.clone()),
    );
    let mut l = ArmLink::new(booting, clock.clone(), "uno", LinkOptions::default());
    assert!(matches!(l.hello(), Err(LinkError::LinkFault { .. })));
    let info = l.connect(3000).expect("answers once booted");
    assert_eq!(info.protocol, 1);
}

/// The device's side of the line with its `DONE` events lost.
struct LoseDones<T> {
    inner: T,
    line: Vec<u8>,
    ready: std::collections::VecDeque<u8>,
}

impl<T: std::io::Read> std::io::Read for LoseDones<T> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        let mut buf = [0u8; 256];
        if let Ok(n) = self.inner.read(&mut buf) {
            for &b in &buf[..n] {
                self.line.push(b);
                if b == b'\n' {
                    let line = std::mem::take(&mut self.line);
                    if !line.starts_with(b"! DONE") {
                        self.ready.extend(line);
                    }
                }
            }
        }
        if self.ready.is_empty() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::WouldBlock,
                "no data",
            ));
        }
        let n = out.len().min(self.ready.len());
        for (o, b) in out.iter_mut().zip(self.ready.drain(..n)) {
            *o = b;
        }
        Ok(n)
    }
}

impl<T: std::io::Write> std::io::Write for LoseDones<T> {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.inner.write(data)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// Regression: `stop()` remembered the seq of the last request (a PING of
/// the heartbeat, during any move longer than watchdog/4) instead of the
/// running move's, so a stopped move whose `DONE ... STOPPED` was lost was
/// taken from `STATUS IDLE` to have run in full.
#[test]
fn a_lost_done_of_a_stopped_move_is_not_taken_for_a_full_move() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 17, 1.0);
    let port = LoseDones {
        inner: SimPort::new(dev.clone(), clock.clone()),
        line: Vec::new(),
        ready: Default::default(),
    };
    let mut l = ArmLink::new(port, clock.clone(), "lossy", LinkOptions::default());
    l.hello().unwrap();
    l.set_position_known();
    let t = l.start_move([3000, 0, 0, 0, 0]).unwrap();
    // the heartbeat runs while the move does
    for _ in 0..3 {
        clock.advance(100);
        l.ping().unwrap();
    }
    l.stop().unwrap();
    assert_eq!(dev.lock().unwrap().state(), DeviceState::Idle);
    match l.wait_move(t) {
        Ok(out) => panic!("a stopped move was reported as {out:?}"),
        Err(LinkError::Timeout { .. }) => {}
        Err(e) => panic!("expected a timeout, got {e}"),
    }
    assert_eq!(l.stats().inferred_dones, 0);
    assert!(!l.position_known());
}

/// Regression: a device that reset while no move ran (its `BOOT` waiting
/// unread) was sent the next MOVE before the host read the `BOOT`, and the
/// rebooted device ran it. The host now takes in what is waiting first.
#[test]
fn a_boot_waiting_between_moves_stops_the_next_move_before_it_is_sent() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 18, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    l.set_position_known();
    assert_eq!(
        l.move_and_wait([100, 0, 0, 0, 0]).unwrap().why,
        DoneReason::Ok
    );
    clock.advance(50);
    dev.lock().unwrap().reboot(clock.now_ms());
    match l.move_and_wait([100, 0, 0, 0, 0]) {
        Err(LinkError::DeviceReset { .. }) => {}
        other => panic!("expected DeviceReset, got {other:?}"),
    }
    assert_eq!(
        dev.lock().unwrap().counters().moves,
        1,
        "the rebooted device ran a MOVE"
    );
    assert_eq!(dev.lock().unwrap().state(), DeviceState::Idle);
    assert!(!l.position_known());
}

/// A latch survives a reset of the device (only RESET clears it), and the
/// host does not forget it on BOOT: after HELLO it asks STATUS, so a
/// latched device is reported latched and a MOVE is refused.
#[test]
fn a_latched_device_stays_latched_through_a_reset_and_a_new_hello() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 19, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    l.estop().unwrap();
    clock.advance(10);
    dev.lock().unwrap().reboot(clock.now_ms());
    assert!(matches!(l.ping(), Err(LinkError::DeviceReset { .. })));
    assert!(l.estop_latched(), "the host forgot the latch on BOOT");
    l.hello().unwrap();
    assert!(l.estop_latched());
    assert_eq!(dev.lock().unwrap().state(), DeviceState::Estop);
    assert!(matches!(
        l.move_and_wait([10, 0, 0, 0, 0]),
        Err(LinkError::Estop { .. })
    ));
    // a host that starts afresh learns it from HELLO too
    let mut l2 = link(&dev, &clock);
    l2.hello().unwrap();
    assert!(l2.estop_latched());
    l2.reset().unwrap();
    assert!(!l2.estop_latched());
    assert_eq!(
        l2.move_and_wait([10, 0, 0, 0, 0]).unwrap().why,
        DoneReason::Ok
    );
    // a FAULT the same way
    let t = l2.start_move([2000, 0, 0, 0, 0]).unwrap();
    clock.advance(600);
    dev.lock().unwrap().poll(clock.now_ms());
    assert!(l2.wait_move(t).is_ok_and(|o| o.why == DoneReason::Watchdog));
    dev.lock().unwrap().reboot(clock.now_ms());
    let mut l3 = link(&dev, &clock);
    l3.hello().unwrap();
    assert!(l3.fault().is_some());
    assert!(!l3.estop_latched());
    assert!(matches!(
        l3.move_and_wait([10, 0, 0, 0, 0]),
        Err(LinkError::Fault { .. })
    ));
}

/// A DONE nobody waited for (the DONE STOPPED of a move stopped during
/// error recovery) must not finish a later move that got the same seq
/// once the seqs wrapped.
#[test]
fn a_stale_done_does_not_finish_a_new_move_with_the_same_seq() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 20, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    let t = l.start_move([3000, 0, 0, 0, 0]).unwrap();
    clock.advance(100);
    l.stop().unwrap();
    // nobody waits for move t; 254 more requests wrap the seq around
    for _ in 0..254 {
        l.ping().unwrap();
    }
    let t2 = l.start_move([1000, 0, 0, 0, 0]).unwrap();
    assert_eq!(t2.seq, t.seq, "the test needs the same seq again");
    let t0 = clock.now_ms();
    let out = l.wait_move(t2).unwrap();
    assert_eq!(out.why, DoneReason::Ok, "{out:?}");
    assert_eq!(out.actual_ms, [1000, 0, 0, 0, 0]);
    assert!(clock.now_ms() - t0 >= 1000);
}

/// A reset the host did not see (its BOOT lost, e.g. merged into a line
/// cut off by the reset): the device refuses the next request ERR 9
/// NOSESSION instead of running it, and the host ends the session.
#[test]
fn an_unseen_reset_refuses_the_next_move_and_ends_the_session() {
    let clock = VirtualClock::new();
    let dev = device(&clock, 21, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().unwrap();
    l.set_position_known();
    assert_eq!(
        l.move_and_wait([100, 0, 0, 0, 0]).unwrap().why,
        DoneReason::Ok
    );
    {
        let mut d = dev.lock().unwrap();
        d.reboot(clock.now_ms());
        d.take_output(); // the BOOT line is lost
    }
    match l.move_and_wait([100, 0, 0, 0, 0]) {
        Err(LinkError::DeviceReset { .. }) => {}
        other => panic!("expected DeviceReset, got {other:?}"),
    }
    assert_eq!(dev.lock().unwrap().counters().moves, 1);
    assert!(!l.position_known());
    assert!(matches!(l.ping(), Err(LinkError::NotConnected { .. })));
    l.hello().unwrap();
    assert_eq!(
        l.move_and_wait([100, 0, 0, 0, 0]).unwrap().why,
        DoneReason::Ok
    );
}

/// A port whose reads fail (a cut cable, a closed pty) while writes still
/// go out; records what was written.
struct ReadsFail {
    inner: SimPort<VirtualClock>,
    fail: Arc<std::sync::atomic::AtomicBool>,
    written: Arc<Mutex<Vec<u8>>>,
}

impl std::io::Read for ReadsFail {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        if self.fail.load(std::sync::atomic::Ordering::SeqCst) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::BrokenPipe,
                "port gone",
            ));
        }
        self.inner.read(out)
    }
}

impl std::io::Write for ReadsFail {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.written.lock().unwrap().extend_from_slice(data);
        self.inner.write(data)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

fn contains(hay: &[u8], needle: &[u8]) -> bool {
    hay.windows(needle.len()).any(|w| w == needle)
}

/// After a port error the session is over, but the cell's motors-off step
/// must still write STOP and the e-stop byte while the port takes writes.
#[test]
fn motors_off_after_a_port_error_still_writes_stop_and_the_estop_byte() {
    use pickcell::cell::cycle::ArmDriver;
    use pickcell::cell::drive::LinkDriver;
    for via_cell_driver in [false, true] {
        let clock = VirtualClock::new();
        let dev = device(&clock, 22, 1.0);
        let fail = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let written = Arc::new(Mutex::new(Vec::new()));
        let port = ReadsFail {
            inner: SimPort::new(dev.clone(), clock.clone()),
            fail: fail.clone(),
            written: written.clone(),
        };
        let mut l = ArmLink::new(port, clock.clone(), "flaky", LinkOptions::default());
        l.hello().unwrap();
        let t = l.start_move([3000, 0, 0, 0, 0]).unwrap();
        fail.store(true, std::sync::atomic::Ordering::SeqCst);
        assert!(matches!(l.wait_move(t), Err(LinkError::Io { .. })));
        written.lock().unwrap().clear();
        let r: Result<(), String> = if via_cell_driver {
            LinkDriver::new(l).motors_off().map_err(|e| e.to_string())
        } else {
            l.motors_off().map_err(|e| e.to_string())
        };
        assert!(r.is_err(), "the link is gone: {r:?}");
        let w = written.lock().unwrap().clone();
        assert!(contains(&w, b" STOP*"), "no STOP written: {w:?}");
        assert!(w.contains(&protocol::ESTOP_BYTE), "no e-stop byte: {w:?}");
        let d = dev.lock().unwrap();
        assert_eq!(
            d.state(),
            DeviceState::Estop,
            "via cell driver: {via_cell_driver}"
        );
    }
}
