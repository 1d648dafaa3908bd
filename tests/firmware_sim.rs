//! The AVR firmware in the loop: `make -C firmware all sim` builds the real
//! firmware ELF and the simavr harness, each test starts the harness (an
//! emulated ATmega328P with UART0 on a pty), talks to it over the pty with
//! the project's own link code (`link::transport::open_serial`, the
//! `link::protocol` codec) and checks PROTOCOL.md's behaviours against what
//! the firmware answers, and the motor timing against the harness's pin log
//! (emulated time, so the timing checks do not depend on the host's load).
//!
//! These tests fail, and say why, when the AVR toolchain or simavr is
//! missing: run `scripts/setup.sh` (they are part of `make test`).

#![cfg(feature = "sim")]

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use pickcell::link::protocol::{
    DeviceLine, DeviceState, DoneReason, ErrorCode, Event, LineReader, MOTORS, OkBody, Reply,
    Request, RxItem, Verb, decode_device_line, encode_request, frame,
};
use pickcell::link::transport::open_serial;
use pickcell::sim::firmware::{self, FirmwareBuild, FirmwareSim, MOTOR_NAMES, PinLog};
use serialport::TTYPort;

/// One tick of the firmware, ns.
const TICK_NS: f64 = 1e6;
/// Interrupt latency allowed on top of the protocol's bounds, ns (a few
/// hundred CPU cycles at 16 MHz).
const ISR_SLACK_NS: u64 = 50_000;
/// Generous bound for a reply over the pty (protocol timeout is 50 ms + line time).
const REPLY_TIMEOUT: Duration = Duration::from_secs(3);

fn firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware")
}

/// Build once per test binary; a missing toolchain fails every test, loudly.
fn build() -> &'static FirmwareBuild {
    static BUILD: OnceLock<Result<FirmwareBuild, String>> = OnceLock::new();
    match BUILD.get_or_init(|| firmware::build(&firmware_dir()).map_err(|e| e.to_string())) {
        Ok(b) => b,
        Err(e) => {
            panic!("firmware build failed (these tests need the AVR toolchain and simavr): {e}")
        }
    }
}

/// An emulated board with the host end of its serial port open.
struct Board {
    sim: FirmwareSim,
    port: TTYPort,
    reader: LineReader,
    /// Bytes read past the end of the last line, fed to `reader` first.
    pending: Vec<u8>,
    /// Events seen while waiting for replies, in order.
    events: Vec<Event>,
    seq: u8,
    _dir: tempfile::TempDir,
}

impl Board {
    /// Start the harness, open its pty and wait for BOOT.
    fn start() -> Board {
        Board::start_elf(&build().elf)
    }

    /// The same with another ELF (the emulator-only test builds).
    fn start_elf(elf: &Path) -> Board {
        let b = FirmwareBuild {
            elf: elf.to_path_buf(),
            ..build().clone()
        };
        let dir = tempfile::tempdir().expect("temp dir");
        let log = dir.path().join("pins.log");
        let sim =
            FirmwareSim::start(&b, &log, None, Duration::from_secs(10)).expect("harness starts");
        let port = open_serial(&sim.pty().to_string_lossy(), 115_200, 20).expect("pty opens");
        let mut board = Board {
            sim,
            port,
            reader: LineReader::host(),
            pending: Vec::new(),
            events: Vec::new(),
            seq: 0,
            _dir: dir,
        };
        let boot = board.wait_event(|e| matches!(e, Event::Boot { .. }), REPLY_TIMEOUT);
        assert_eq!(
            boot,
            Event::Boot {
                protocol: 1,
                fw_version: "0.1.0".into()
            }
        );
        board.events.clear();
        board
    }

    fn send_raw(&mut self, bytes: &[u8]) {
        self.port.write_all(bytes).expect("write to pty");
        self.port.flush().expect("flush pty");
    }

    /// The next complete device line (or TooLong), waiting until `deadline`.
    fn next_item(&mut self, deadline: Instant) -> Option<RxItem> {
        let mut buf = [0u8; 256];
        loop {
            if Instant::now() >= deadline {
                return None;
            }
            match self.port.read(&mut buf) {
                Ok(n) => {
                    // Items complete one by one; keep the rest buffered in the reader.
                    for (i, &b) in buf[..n].iter().enumerate() {
                        if let Some(item) = self.reader.push(b) {
                            let rest = buf[i + 1..n].to_vec();
                            self.pending.extend(rest);
                            return Some(item);
                        }
                    }
                }
                Err(e)
                    if e.kind() == std::io::ErrorKind::TimedOut
                        || e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(e) => panic!("read from pty: {e}"),
            }
        }
    }

    /// The next decoded device line.
    fn next_line(&mut self, timeout: Duration) -> Option<DeviceLine> {
        let deadline = Instant::now() + timeout;
        let item = self.take_pending().or_else(|| self.next_item(deadline))?;
        match item {
            RxItem::Line(l) => Some(decode_device_line(&l).unwrap_or_else(|e| {
                panic!(
                    "firmware sent a line the host cannot use ({e}): {:?}",
                    String::from_utf8_lossy(&l)
                )
            })),
            other => panic!("firmware sent {other:?}"),
        }
    }

    /// Send a request line as bytes and wait for the reply with `seq`,
    /// keeping events. Every request line goes through here or `request`.
    fn request_bytes(&mut self, bytes: &[u8], seq: u8) -> Reply {
        self.send_raw(bytes);
        let deadline = Instant::now() + REPLY_TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.next_line(left) {
                Some(DeviceLine::Reply(r)) if r.seq() == seq => return r,
                Some(DeviceLine::Reply(r)) => {
                    panic!("reply for seq {} while waiting for {seq}: {r:?}", r.seq())
                }
                Some(DeviceLine::Event(e)) => self.events.push(e),
                None => panic!(
                    "no reply to {:?} within {REPLY_TIMEOUT:?}",
                    String::from_utf8_lossy(bytes)
                ),
            }
        }
    }

    /// A new request with the next seq.
    fn request(&mut self, req: Request) -> Reply {
        self.seq = self.seq.wrapping_add(1);
        let seq = self.seq;
        self.request_bytes(&encode_request(seq, &req), seq)
    }

    fn ok(&mut self, req: Request) -> Vec<String> {
        match self.request(req) {
            Reply::Ok { fields, .. } => fields,
            other => panic!("{req:?} refused: {other:?}"),
        }
    }

    fn err(&mut self, req: Request) -> ErrorCode {
        match self.request(req) {
            Reply::Err { code, .. } => code,
            other => panic!("{req:?} accepted, expected a refusal: {other:?}"),
        }
    }

    fn status(&mut self) -> (DeviceState, [i32; MOTORS]) {
        let fields = self.ok(Request::Status);
        match OkBody::parse(Verb::Status, &fields) {
            Ok(OkBody::Status(s)) => (s.state, s.remaining_ms),
            other => panic!("STATUS reply {fields:?} does not parse: {other:?}"),
        }
    }

    /// Wait for an event matching `pred` (already seen ones count first).
    fn wait_event(&mut self, pred: impl Fn(&Event) -> bool, timeout: Duration) -> Event {
        if let Some(i) = self.events.iter().position(&pred) {
            return self.events.remove(i);
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.next_line(left) {
                Some(DeviceLine::Event(e)) if pred(&e) => return e,
                Some(DeviceLine::Event(e)) => self.events.push(e),
                Some(DeviceLine::Reply(r)) => panic!("unexpected reply {r:?}"),
                None => panic!(
                    "event not seen within {timeout:?}; events so far: {:?}",
                    self.events
                ),
            }
        }
    }

    /// Wait for the DONE of the move started by `seq`, sending PING every
    /// 100 ms (watchdog_ms / 5) meanwhile.
    fn wait_done_pinging(&mut self, seq: u8, timeout: Duration) -> ([i32; MOTORS], DoneReason) {
        let deadline = Instant::now() + timeout;
        loop {
            let found = self
                .events
                .iter()
                .position(|e| matches!(e, Event::Done { seq: s, .. } if *s == seq));
            if let Some(Event::Done { actual_ms, why, .. }) = found.map(|i| self.events.remove(i)) {
                return (actual_ms, why);
            }
            assert!(
                Instant::now() < deadline,
                "no DONE {seq} within {timeout:?}"
            );
            let wait_until = Instant::now() + Duration::from_millis(100);
            while Instant::now() < wait_until {
                let left = wait_until.saturating_duration_since(Instant::now());
                match self.next_line(left) {
                    Some(DeviceLine::Event(e)) => self.events.push(e),
                    Some(DeviceLine::Reply(r)) => panic!("unexpected reply {r:?}"),
                    None => break,
                }
            }
            if !self
                .events
                .iter()
                .any(|e| matches!(e, Event::Done { seq: s, .. } if *s == seq))
            {
                self.ok(Request::Ping);
            }
        }
    }

    /// The pin log as written so far (waits a little for the harness to
    /// write the lines of what was just answered).
    fn log(&self) -> PinLog {
        std::thread::sleep(Duration::from_millis(20));
        self.sim.read_log().expect("pin log parses")
    }
}

// `Board::pending`: bytes read past the end of a line, fed before reading more.
impl Board {
    fn take_pending(&mut self) -> Option<RxItem> {
        while !self.pending.is_empty() {
            let b = self.pending.remove(0);
            if let Some(item) = self.reader.push(b) {
                return Some(item);
            }
        }
        None
    }
}

/// Runs of each motor that started after `from_ns`.
fn runs_after(log: &PinLog, from_ns: u64) -> Vec<firmware::MotorRun> {
    log.runs()
        .into_iter()
        .filter(|r| r.on_ns >= from_ns)
        .collect()
}

/// Emulated time of the last '\n' received so far, ns.
fn last_eol(log: &PinLog) -> u64 {
    *log.rx_times(b'\n')
        .last()
        .expect("the harness logged a received line")
}

/// Check one finished move in the pin log: per motor exactly one run, in the
/// commanded direction, for the commanded ms within +-1 ms; returns the
/// timing errors (ms) of the motors that ran.
fn check_runs(log: &PinLog, from_ns: u64, commanded: [i32; MOTORS]) -> Vec<(usize, f64)> {
    let runs = runs_after(log, from_ns);
    let mut errors = Vec::new();
    for (m, &ms) in commanded.iter().enumerate() {
        let mine: Vec<_> = runs.iter().filter(|r| r.motor == m).collect();
        if ms == 0 {
            assert!(
                mine.is_empty(),
                "{} commanded 0 ms but ran: {mine:?}",
                MOTOR_NAMES[m]
            );
            continue;
        }
        assert_eq!(
            mine.len(),
            1,
            "{}: expected one run, log has {mine:?}",
            MOTOR_NAMES[m]
        );
        let r = mine[0];
        assert_eq!(
            r.dir as i32,
            ms.signum(),
            "{} ran the wrong way",
            MOTOR_NAMES[m]
        );
        let d = r
            .duration_ms()
            .unwrap_or_else(|| panic!("{} still on", MOTOR_NAMES[m]));
        let err = d - ms.abs() as f64;
        assert!(
            err.abs() <= 1.0,
            "{}: ran {d:.4} ms for {} ms commanded",
            MOTOR_NAMES[m],
            ms.abs()
        );
        errors.push((m, err));
    }
    assert!(
        log.both_directions_on().is_empty(),
        "both pins of a motor on: {:?}",
        log.both_directions_on()
    );
    errors
}

#[test]
fn boot_and_hello_report_the_limits() {
    let mut b = Board::start();
    let fields = b.ok(Request::Hello);
    match OkBody::parse(Verb::Hello, &fields) {
        Ok(OkBody::Hello(h)) => {
            assert_eq!(h.protocol, 1);
            assert_eq!(h.fw_version, "0.1.0");
            assert_eq!(h.motors, 5);
            assert_eq!(h.max_ms, 10_000);
            assert_eq!(h.watchdog_ms, 500);
        }
        other => panic!("HELLO reply {fields:?}: {other:?}"),
    }
    assert_eq!(b.status(), (DeviceState::Idle, [0; MOTORS]));
    // Nothing moved at power-up.
    assert!(b.log().runs().is_empty());
    // SIM verbs are the simulator's: the firmware does not know them.
    let line = frame(&format!("@{} SIM POSE", b.seq.wrapping_add(1)));
    b.seq = b.seq.wrapping_add(1);
    let seq = b.seq;
    assert_eq!(
        b.request_bytes(&line, seq),
        Reply::Err {
            seq,
            code: ErrorCode::Unknown
        }
    );
}

#[test]
fn move_runs_each_motor_for_its_ms_and_done_reports_it() {
    let mut b = Board::start();
    b.ok(Request::Hello);
    let cmd = [120, -80, 0, 45, -33];
    let from = b.log().last_ns();
    b.ok(Request::Move(cmd));
    let seq = b.seq;
    let (actual, why) = b.wait_done_pinging(seq, Duration::from_secs(5));
    assert_eq!(why, DoneReason::Ok);
    assert_eq!(actual, cmd, "DONE reports the ms each motor ran");
    let log = b.log();
    let errors = check_runs(&log, from, cmd);
    for (m, e) in &errors {
        println!(
            "timing: {} commanded {} ms, pin error {:+.4} ms",
            MOTOR_NAMES[*m], cmd[*m], e
        );
    }
    // A move twice as long as the watchdog, kept alive by PINGs.
    let from = log.last_ns();
    let cmd = [0, 0, 1000, 0, 0];
    b.ok(Request::Move(cmd));
    let seq = b.seq;
    let (actual, why) = b.wait_done_pinging(seq, Duration::from_secs(8));
    assert_eq!((actual, why), (cmd, DoneReason::Ok));
    for (m, e) in check_runs(&b.log(), from, cmd) {
        println!(
            "timing: {} commanded {} ms, pin error {:+.4} ms",
            MOTOR_NAMES[m], cmd[m], e
        );
    }
}

#[test]
fn retransmitted_move_is_answered_again_and_runs_once() {
    let mut b = Board::start();
    b.ok(Request::Hello);
    let from = b.log().last_ns();
    b.seq = b.seq.wrapping_add(1);
    let seq = b.seq;
    let cmd = [60, 0, -40, 0, 0];
    let line = encode_request(seq, &Request::Move(cmd));
    let first = b.request_bytes(&line, seq);
    let again = b.request_bytes(&line, seq);
    assert_eq!(
        first,
        Reply::Ok {
            seq,
            fields: vec![]
        }
    );
    assert_eq!(again, first, "the remembered response is sent again");
    let (actual, why) = b.wait_done_pinging(seq, Duration::from_secs(5));
    assert_eq!((actual, why), (cmd, DoneReason::Ok));
    // A late duplicate after the DONE is still not executed.
    assert_eq!(b.request_bytes(&line, seq), first);
    std::thread::sleep(Duration::from_millis(100));
    check_runs(&b.log(), from, cmd);
    assert!(
        !b.events.iter().any(|e| matches!(e, Event::Done { .. })),
        "only one DONE: {:?}",
        b.events
    );
}

#[test]
fn corrupted_and_overlong_lines_are_naked_and_move_nothing() {
    let mut b = Board::start();
    b.ok(Request::Hello);
    let from = b.log().last_ns();
    // A MOVE with one digit changed after the CRC was computed.
    let mut line = encode_request(b.seq.wrapping_add(1), &Request::Move([500, 0, 0, 0, 0]));
    let pos = line.iter().position(|&c| c == b'5').expect("digit");
    line[pos] = b'9';
    b.send_raw(&line);
    assert_eq!(
        b.wait_event(|e| matches!(e, Event::Nak(_)), REPLY_TIMEOUT),
        Event::Nak(ErrorCode::Crc)
    );
    // No '*' at all.
    b.send_raw(b"@9 MOVE 500 0 0 0 0\n");
    assert_eq!(
        b.wait_event(|e| matches!(e, Event::Nak(_)), REPLY_TIMEOUT),
        Event::Nak(ErrorCode::Crc)
    );
    // 120 bytes before the '\n'.
    let mut long = vec![b'A'; 120];
    long.push(b'\n');
    b.send_raw(&long);
    assert_eq!(
        b.wait_event(|e| matches!(e, Event::Nak(_)), REPLY_TIMEOUT),
        Event::Nak(ErrorCode::TooLong)
    );
    // The device still works, and nothing ran.
    assert_eq!(b.status(), (DeviceState::Idle, [0; MOTORS]));
    assert!(runs_after(&b.log(), from).is_empty());
}

#[test]
fn range_and_busy_refuse_and_run_nothing_extra() {
    let mut b = Board::start();
    b.ok(Request::Hello);
    let from = b.log().last_ns();
    assert_eq!(b.err(Request::Move([10_001, 0, 0, 0, 0])), ErrorCode::Range);
    assert_eq!(
        b.err(Request::Move([0, 0, 0, 0, -10_001])),
        ErrorCode::Range
    );
    assert!(
        runs_after(&b.log(), from).is_empty(),
        "a refused MOVE moved a motor"
    );
    let cmd = [0, 300, 0, 0, 0];
    b.ok(Request::Move(cmd));
    let seq = b.seq;
    let (state, rem) = b.status();
    assert_eq!(state, DeviceState::Moving);
    assert!(rem[1] > 0 && rem[1] <= 300, "remaining {rem:?}");
    assert_eq!(b.err(Request::Move([5, 0, 0, 0, 0])), ErrorCode::Busy);
    let (actual, why) = b.wait_done_pinging(seq, Duration::from_secs(5));
    assert_eq!((actual, why), (cmd, DoneReason::Ok));
    check_runs(&b.log(), from, cmd);
}

#[test]
fn stop_ends_the_move_and_done_says_what_ran() {
    let mut b = Board::start();
    b.ok(Request::Hello);
    let from = b.log().last_ns();
    b.ok(Request::Move([3000, -3000, 0, 0, 2000]));
    let seq = b.seq;
    std::thread::sleep(Duration::from_millis(150));
    b.ok(Request::Stop);
    let stop_eol = last_eol(&b.log());
    let done = b.wait_event(|e| matches!(e, Event::Done { .. }), REPLY_TIMEOUT);
    let Event::Done {
        seq: s,
        actual_ms,
        why,
    } = done
    else {
        unreachable!()
    };
    assert_eq!((s, why), (seq, DoneReason::Stopped));
    let log = b.log();
    let off = log.all_off_from(stop_eol).expect("motors off after STOP");
    assert!(
        off - stop_eol < 5_000_000,
        "STOP took {} ns",
        off - stop_eol
    );
    for r in runs_after(&log, from) {
        let d = r.duration_ms().expect("off");
        let reported = actual_ms[r.motor].abs() as f64;
        assert!(
            (d - reported).abs() <= 1.0,
            "{}: pins {d} ms, DONE {reported} ms",
            MOTOR_NAMES[r.motor]
        );
        assert_eq!(actual_ms[r.motor].signum(), r.dir as i32);
    }
    assert!(actual_ms[0] > 0 && actual_ms[0] < 3000);
    assert_eq!(b.status(), (DeviceState::Idle, [0; MOTORS]));
}

#[test]
fn estop_inside_a_line_stops_within_1ms_and_latches_until_reset() {
    let mut b = Board::start();
    b.ok(Request::Hello);
    let from = b.log().last_ns();
    b.ok(Request::Move([2000, 2000, -2000, 2000, -2000]));
    let seq = b.seq;
    std::thread::sleep(Duration::from_millis(120));
    b.ok(Request::Ping);
    // Ctrl-X in the middle of a line (the line's start is already in the
    // device): the partial line is discarded, the next line is a clean PING.
    // Each part is its own write so that the e-stop byte's time on the wire
    // is its own, not that of the bytes queued before it.
    b.send_raw(b"@77 MOVE 10 ");
    std::thread::sleep(Duration::from_millis(30));
    b.send_raw(&[0x18]);
    std::thread::sleep(Duration::from_millis(30));
    let next = b.seq.wrapping_add(1);
    b.seq = next;
    let ping = encode_request(next, &Request::Ping);
    assert_eq!(
        b.request_bytes(&ping, next),
        Reply::Ok {
            seq: next,
            fields: vec![]
        }
    );
    let estop = b.wait_event(|e| matches!(e, Event::Estop), REPLY_TIMEOUT);
    assert_eq!(estop, Event::Estop);
    let Event::Done {
        seq: s,
        actual_ms,
        why,
    } = b.wait_event(|e| matches!(e, Event::Done { .. }), REPLY_TIMEOUT)
    else {
        unreachable!()
    };
    assert_eq!((s, why), (seq, DoneReason::Estop));
    let log = b.log();
    let t_x = *log.rx_times(0x18).last().expect("0x18 logged");
    let off = log.all_off_from(t_x).expect("all motors off");
    let latency = off - t_x;
    println!(
        "timing: e-stop to all motors off {:.4} ms",
        latency as f64 / TICK_NS
    );
    assert!(latency <= 1_000_000, "e-stop took {latency} ns");
    for r in runs_after(&log, from) {
        let d = r.duration_ms().expect("off");
        assert!((d - actual_ms[r.motor].abs() as f64).abs() <= 1.0);
    }
    assert!(log.both_directions_on().is_empty());
    assert_eq!(b.status(), (DeviceState::Estop, [0; MOTORS]));
    assert_eq!(b.err(Request::Move([10, 0, 0, 0, 0])), ErrorCode::Estop);
    b.ok(Request::Reset);
    assert_eq!(b.status(), (DeviceState::Idle, [0; MOTORS]));
    let from = b.log().last_ns();
    b.ok(Request::Move([0, 0, 0, 20, 0]));
    let seq = b.seq;
    let (actual, _) = b.wait_done_pinging(seq, Duration::from_secs(5));
    assert_eq!(actual, [0, 0, 0, 20, 0]);
    check_runs(&b.log(), from, [0, 0, 0, 20, 0]);
}

#[test]
fn silent_host_trips_the_watchdog_within_one_tick() {
    let mut b = Board::start();
    b.ok(Request::Hello);
    let from = b.log().last_ns();
    b.ok(Request::Move([4000, 0, 0, -4000, 0]));
    let seq = b.seq;
    let move_eol = last_eol(&b.log());
    // No PING: the device must stop on its own.
    let fault = b.wait_event(|e| matches!(e, Event::Fault(_)), Duration::from_secs(5));
    assert_eq!(fault, Event::Fault("WATCHDOG".into()));
    let Event::Done {
        seq: s,
        actual_ms,
        why,
    } = b.wait_event(|e| matches!(e, Event::Done { .. }), REPLY_TIMEOUT)
    else {
        unreachable!()
    };
    assert_eq!((s, why), (seq, DoneReason::Watchdog));
    let log = b.log();
    let expiry = move_eol + 500 * 1_000_000;
    let runs = runs_after(&log, from);
    assert_eq!(runs.len(), 2, "base and wrist ran: {runs:?}");
    let off = runs
        .iter()
        .map(|r| r.off_ns.expect("off"))
        .max()
        .expect("runs");
    assert_eq!(log.all_off_from(off), Some(off));
    let late = off as i64 - expiry as i64;
    println!(
        "timing: watchdog off {:+.4} ms after expiry",
        late as f64 / TICK_NS
    );
    assert!(late >= 0, "watchdog fired {} ns early", -late);
    assert!(
        late as u64 <= 1_000_000 + ISR_SLACK_NS,
        "watchdog off {late} ns after expiry"
    );
    for r in runs_after(&log, from) {
        let d = r.duration_ms().expect("off");
        assert!(
            (d - actual_ms[r.motor].abs() as f64).abs() <= 1.0,
            "{d} vs {actual_ms:?}"
        );
    }
    assert_eq!(b.status(), (DeviceState::Fault, [0; MOTORS]));
    assert_eq!(b.err(Request::Move([10, 0, 0, 0, 0])), ErrorCode::Fault);
    b.ok(Request::Reset);
    assert_eq!(b.status(), (DeviceState::Idle, [0; MOTORS]));
}

/// PROTOCOL.md: the AVR hardware watchdog resets a chip whose main loop
/// hangs (motors off, BOOT). The emulator-only build hangs its main loop on
/// `LED 1` while a move runs; the tick interrupt keeps the motor on, the
/// main loop stops kicking the watchdog, and the chip resets after the
/// watchdog's 250 ms, before the protocol watchdog's 500 ms.
#[test]
fn hung_main_loop_is_reset_by_the_avr_watchdog() {
    let hang_elf = build().elf.with_file_name("pickcell-hangtest.elf");
    let mut b = Board::start_elf(&hang_elf);
    b.ok(Request::Hello);
    b.ok(Request::Move([3000, 0, 0, 0, 0]));
    b.seq = b.seq.wrapping_add(1);
    b.send_raw(&encode_request(b.seq, &Request::Led(true)));
    let boot = b.wait_event(|e| matches!(e, Event::Boot { .. }), Duration::from_secs(5));
    assert!(matches!(boot, Event::Boot { protocol: 1, .. }));
    let log = b.log();
    let hang_eol = last_eol(&log);
    let reset_ns = log
        .entries
        .iter()
        .filter_map(|e| match *e {
            firmware::LogEntry::Reset { t_ns, .. } if t_ns > hang_eol => Some(t_ns),
            _ => None,
        })
        .next()
        .expect("the watchdog reset the MCU");
    let after_ms = (reset_ns - hang_eol) as f64 / 1e6;
    println!("timing: AVR watchdog reset {after_ms:.2} ms after the main loop hung");
    assert!(
        (200.0..=300.0).contains(&after_ms),
        "reset {after_ms} ms after the hang"
    );
    let base = runs_after(&log, 0);
    assert_eq!(base.len(), 1, "{base:?}");
    assert_eq!(base[0].off_ns, Some(reset_ns), "base off at the reset");
    // After the reset: a fresh device, motors off, nothing remembered.
    let fields = b.ok(Request::Hello);
    assert_eq!(fields[0], "PICKCELL");
    assert_eq!(b.status(), (DeviceState::Idle, [0; MOTORS]));
}

/// PROTOCOL.md: only RESET clears a latch, and a reset of the chip is not
/// RESET. The firmware keeps the latch in EEPROM: e-stop, then the AVR
/// watchdog resets the chip (the hang-test build hangs on `LED 1`); the
/// rebooted chip refuses everything but HELLO (`ERR 9 NOSESSION`), and
/// after HELLO it is still ESTOP and refuses MOVE. After RESET the next
/// reset finds it IDLE.
#[test]
fn estop_latch_survives_a_watchdog_reset_and_nothing_runs_before_hello() {
    let hang_elf = build().elf.with_file_name("pickcell-hangtest.elf");
    let mut b = Board::start_elf(&hang_elf);
    let hang = |b: &mut Board| {
        b.seq = b.seq.wrapping_add(1);
        b.send_raw(&encode_request(b.seq, &Request::Led(true)));
        b.wait_event(|e| matches!(e, Event::Boot { .. }), Duration::from_secs(5));
        b.events.clear();
    };
    b.ok(Request::Hello);
    b.ok(Request::Move([3000, 0, 0, 0, 0]));
    b.send_raw(&[0x18]);
    b.wait_event(|e| matches!(e, Event::Estop), REPLY_TIMEOUT);
    hang(&mut b);
    assert_eq!(b.err(Request::Status), ErrorCode::NoSession);
    assert_eq!(
        b.err(Request::Move([100, 0, 0, 0, 0])),
        ErrorCode::NoSession
    );
    b.ok(Request::Hello);
    assert_eq!(b.status(), (DeviceState::Estop, [0; MOTORS]));
    assert_eq!(b.err(Request::Move([100, 0, 0, 0, 0])), ErrorCode::Estop);
    b.ok(Request::Reset);
    hang(&mut b);
    b.ok(Request::Hello);
    assert_eq!(b.status(), (DeviceState::Idle, [0; MOTORS]));
    // only the first move ran (until the e-stop byte)
    let runs = runs_after(&b.log(), 0);
    assert_eq!(runs.len(), 1, "{runs:?}");
}

#[test]
fn led_pin_follows_led_requests() {
    let mut b = Board::start();
    b.ok(Request::Hello);
    b.ok(Request::Led(true));
    let on = b
        .log()
        .entries
        .iter()
        .filter(|e| {
            matches!(
                e,
                firmware::LogEntry::Pin {
                    pin: firmware::Pin::Led,
                    high: true,
                    ..
                }
            )
        })
        .count();
    assert_eq!(on, 1);
    b.ok(Request::Led(false));
    let off = b
        .log()
        .entries
        .iter()
        .filter(|e| {
            matches!(
                e,
                firmware::LogEntry::Pin {
                    pin: firmware::Pin::Led,
                    high: false,
                    ..
                }
            )
        })
        .count();
    assert_eq!(off, 1);
}

// ------------------------------------------------------------ with ArmLink

mod with_armlink {
    use super::*;
    use pickcell::link::client::{ArmLink, LinkError, LinkOptions};
    use pickcell::link::clock::SystemClock;
    use pickcell::link::transport::{FaultConfig, FaultyTransport};
    use std::sync::Arc;

    fn start_sim() -> (FirmwareSim, tempfile::TempDir) {
        let dir = tempfile::tempdir().expect("temp dir");
        let log = dir.path().join("pins.log");
        let sim = FirmwareSim::start(build(), &log, None, Duration::from_secs(10))
            .expect("harness starts");
        (sim, dir)
    }

    fn opts() -> LinkOptions {
        // The pty and the emulator add scheduling delay on a loaded machine:
        // a generous response timeout, the protocol's retry count.
        LinkOptions {
            response_timeout_ms: 200,
            ..LinkOptions::default()
        }
    }

    fn link(sim: &FirmwareSim) -> ArmLink<TTYPort, SystemClock> {
        let name = sim.pty().to_string_lossy().to_string();
        let tty = open_serial(&name, 115_200, 2).expect("pty opens");
        ArmLink::new(tty, SystemClock::new(), name, opts())
    }

    #[test]
    fn armlink_session_against_the_firmware() {
        let (sim, _dir) = start_sim();
        let mut l = link(&sim);
        let info = l.hello().expect("HELLO");
        assert_eq!(info.fw_version, "0.1.0");
        assert_eq!(
            (info.protocol, info.max_ms, info.watchdog_ms),
            (1, 10_000, 500)
        );

        // A move longer than the watchdog: ArmLink's PING heartbeat keeps it alive.
        let from = sim.read_log().expect("log").last_ns();
        let cmd = [1200, 0, -700, 0, 150];
        let out = l.move_and_wait(cmd).expect("move runs to its DONE");
        assert_eq!(
            (out.actual_ms, out.why, out.inferred),
            (cmd, DoneReason::Ok, false)
        );
        std::thread::sleep(Duration::from_millis(20));
        let errs = check_runs(&sim.read_log().expect("log"), from, cmd);
        for (m, e) in errs {
            println!(
                "timing (ArmLink): {} commanded {} ms, pin error {:+.4} ms",
                MOTOR_NAMES[m], cmd[m], e
            );
        }
        assert!(l.stats().heartbeats >= 4, "heartbeats: {:?}", l.stats());
        assert_eq!(l.status().expect("STATUS").state, DeviceState::Idle);

        // The device's max is enforced by the host before sending.
        assert!(matches!(
            l.start_move([10_001, 0, 0, 0, 0]),
            Err(LinkError::Range { .. })
        ));

        // STOP during a move.
        let t = l.start_move([3000, 0, 0, 0, 0]).expect("accepted");
        std::thread::sleep(Duration::from_millis(100));
        l.stop().expect("STOP");
        let out = l.wait_move(t).expect("DONE after STOP");
        assert_eq!(out.why, DoneReason::Stopped);
        assert!(out.actual_ms[0] > 0 && out.actual_ms[0] < 3000);

        // E-stop latches until RESET.
        let t = l.start_move([0, 2000, 0, 0, 0]).expect("accepted");
        std::thread::sleep(Duration::from_millis(50));
        l.estop().expect("device confirms the e-stop");
        assert!(l.estop_latched());
        let out = l.wait_move(t).expect("DONE after e-stop");
        assert_eq!(out.why, DoneReason::Estop);
        assert!(matches!(
            l.start_move([0, 10, 0, 0, 0]),
            Err(LinkError::Estop { .. })
        ));
        l.reset().expect("RESET");
        let out = l
            .move_and_wait([0, 0, 0, 25, 0])
            .expect("moves again after RESET");
        assert_eq!(out.actual_ms, [0, 0, 0, 25, 0]);
        l.led(true).expect("LED");
        assert!(sim.read_log().expect("log").both_directions_on().is_empty());
    }

    /// Corrupted and dropped lines in both directions: ArmLink retransmits,
    /// the firmware answers retransmissions from memory, and every move runs
    /// exactly once for its commanded time.
    #[test]
    fn armlink_retransmits_over_a_faulty_line_and_each_move_runs_once() {
        let (sim, _dir) = start_sim();
        let name = sim.pty().to_string_lossy().to_string();
        let tty = open_serial(&name, 115_200, 2).expect("pty opens");
        let faults = FaultConfig {
            corrupt_p: 0.004,
            drop_line_q: 0.05,
            spare_estop: true,
            seed: 7,
            ..FaultConfig::default()
        };
        let clock = SystemClock::new();
        let port = FaultyTransport::new(tty, faults, Arc::new(clock.clone()));
        let mut l = ArmLink::new(port, clock, name, opts());
        // HELLO itself may be lost; try a few times.
        let mut hello = Err(());
        for _ in 0..5 {
            if l.hello().is_ok() {
                hello = Ok(());
                break;
            }
        }
        hello.expect("HELLO through the faulty line");
        let from = sim.read_log().expect("log").last_ns();
        let cmds = [
            [40, 0, 0, 0, 0],
            [0, -30, 0, 0, 0],
            [0, 0, 25, 0, 0],
            [0, 0, 0, -35, 0],
            [0, 0, 0, 0, 20],
            [15, 15, -15, 15, -15],
        ];
        let mut ran = Vec::new();
        for cmd in cmds {
            match l.move_and_wait(cmd) {
                Ok(out) => ran.push((cmd, out)),
                Err(e) => panic!("move {cmd:?} failed over the faulty line: {e}"),
            }
        }
        std::thread::sleep(Duration::from_millis(20));
        let log = sim.read_log().expect("log");
        let runs = runs_after(&log, from);
        // One run per non-zero motor of each command: nothing ran twice.
        let expected: usize = cmds
            .iter()
            .map(|c| c.iter().filter(|m| **m != 0).count())
            .sum();
        assert_eq!(runs.len(), expected, "runs {runs:?}");
        for r in &runs {
            let d = r.duration_ms().expect("off");
            assert!(
                cmds.iter().any(|c| c[r.motor].signum() == r.dir as i32
                    && (d - c[r.motor].abs() as f64).abs() <= 1.0),
                "unexpected run {r:?}"
            );
        }
        let st = l.transport().stats();
        println!(
            "faulty line: {} bytes, {} corrupted, {} lines dropped; link: {:?}",
            st.bytes,
            st.corrupted,
            st.dropped_lines,
            l.stats()
        );
        assert!(l.stats().retransmissions > 0 || st.corrupted + st.dropped_lines == 0);
        for (cmd, out) in ran {
            assert_eq!(out.why, DoneReason::Ok);
            if !out.inferred {
                assert_eq!(out.actual_ms, cmd);
            }
        }
    }

    /// The pin log drives the Rust twin: after a move through the firmware
    /// the twin stands where the same twin driven directly for the pins'
    /// on-times stands (the simulator's own arm model, the firmware's timing).
    #[test]
    fn pin_log_drives_the_twin_like_the_firmware_ran_it() {
        use pickcell::config::CellConfig;
        use pickcell::sim::device::new_cell;
        use pickcell::sim::firmware::PinFollower;

        let cfg = CellConfig::default_cell().expect("default config");
        let (sim, _dir) = start_sim();
        let cell = new_cell(&cfg, 3);
        let home = cell.lock().expect("cell").true_joints();
        let follower = PinFollower::spawn(sim.log_path(), cell.clone(), Duration::from_millis(5));
        let mut l = link(&sim);
        l.hello().expect("HELLO");
        let cmd = [700, -600, 0, 0, 0];
        let out = l.move_and_wait(cmd).expect("move");
        assert_eq!(out.actual_ms, cmd);
        std::thread::sleep(Duration::from_millis(50));
        let driver = follower.stop().expect("follower read the log");
        assert!(driver.applied > 0);
        let got = cell.lock().expect("cell").true_joints();

        let mut reference = new_cell(&cfg, 3).lock().expect("cell").clone();
        let runs = sim.read_log().expect("log").runs();
        reference.arm.begin_move();
        for r in &runs {
            let ms = r.duration_ms().expect("off");
            let pickcell::sim::arm::SimCell { arm, world } = &mut reference;
            arm.drive(world, r.motor, r.dir, 0.0, ms);
        }
        let want = reference.arm.true_joints();
        assert!(
            (got.base_rad - want.base_rad).abs() < 1e-6,
            "{got:?} vs {want:?}"
        );
        assert!(
            (got.shoulder_rad - want.shoulder_rad).abs() < 1e-6,
            "{got:?} vs {want:?}"
        );
        assert_eq!(got.elbow_rad, home.elbow_rad);
        // It moved, the way the command said: base + (counter-clockwise), shoulder - (lowers).
        assert!(
            got.base_rad - home.base_rad > 0.5f64.to_radians(),
            "{home:?} -> {got:?}"
        );
        assert!(
            home.shoulder_rad - got.shoulder_rad > 0.5f64.to_radians(),
            "{home:?} -> {got:?}"
        );
    }
}

/// The real binary: `pickcell sim-device --firmware --link PATH` serves the
/// emulated firmware; ArmLink moves a motor through it; on Ctrl-C (SIGINT)
/// it reports the motor runs and where the twin ended.
#[test]
fn sim_device_firmware_command_serves_the_emulated_board() {
    use pickcell::link::client::{ArmLink, LinkOptions};
    use pickcell::link::clock::SystemClock;
    use std::process::{Command, Stdio};

    build(); // fail here, clearly, without the toolchain
    let dir = tempfile::tempdir().expect("temp dir");
    let link_path = dir.path().join("tty");
    let log = dir.path().join("pins.log");
    let mut child = Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .args(["sim-device", "--firmware", "--seed", "4", "--link"])
        .arg(&link_path)
        .arg("--pin-log")
        .arg(&log)
        .arg("--firmware-dir")
        .arg(firmware_dir())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("pickcell runs");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !link_path.exists() {
        assert!(Instant::now() < deadline, "no pty link within 60 s");
        assert!(
            child.try_wait().expect("wait").is_none(),
            "sim-device exited early"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let name = link_path.to_string_lossy().to_string();
    let tty = open_serial(&name, 115_200, 2).expect("link opens");
    let opts = LinkOptions {
        response_timeout_ms: 200,
        ..LinkOptions::default()
    };
    let mut l = ArmLink::new(tty, SystemClock::new(), name, opts);
    assert_eq!(l.hello().expect("HELLO").fw_version, "0.1.0");
    let out = l.move_and_wait([0, 0, 0, 300, 0]).expect("move");
    assert_eq!(out.actual_ms, [0, 0, 0, 300, 0]);
    drop(l);
    // SAFETY: kill(2) on the child we spawned, by its pid.
    let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    assert_eq!(rc, 0);
    let out = child.wait_with_output().expect("sim-device ends");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "sim-device failed: {err}");
    assert!(err.contains("1 motor runs"), "{err}");
    assert!(err.contains("wrist"), "{err}");
    let runs = PinLog::read(&log).expect("pin log kept").runs();
    assert_eq!(runs.len(), 1);
    assert_eq!((runs[0].motor, runs[0].dir), (3, 1));
    assert!(
        std::fs::symlink_metadata(&link_path).is_err(),
        "the link is removed on exit"
    );
}

/// Many moves with every motor at once, random signed on-times (seeded):
/// every run within +-1 ms of its command; prints the error statistics.
#[test]
fn timing_errors_over_many_moves_stay_within_a_tick() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20);
    let mut b = Board::start();
    b.ok(Request::Hello);
    let mut errors = Vec::new();
    for _ in 0..20 {
        let mut cmd = [0i32; MOTORS];
        for c in cmd.iter_mut() {
            *c = rng.gen_range(-150..=150);
        }
        let from = b.log().last_ns();
        b.ok(Request::Move(cmd));
        let seq = b.seq;
        let (actual, why) = b.wait_done_pinging(seq, Duration::from_secs(5));
        assert_eq!((actual, why), (cmd, DoneReason::Ok));
        errors.extend(check_runs(&b.log(), from, cmd).into_iter().map(|(_, e)| e));
    }
    let n = errors.len() as f64;
    let mean = errors.iter().sum::<f64>() / n;
    let max = errors.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    println!(
        "timing: {} runs, pin error mean {mean:+.4} ms, max |error| {max:.4} ms",
        errors.len()
    );
    assert!(max <= 1.0);
}
