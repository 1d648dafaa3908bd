//! `SimDevice`: the arm's microcontroller, simulated. It speaks PROTOCOL.md
//! with the same codec as the host (`link::protocol`), with the device's
//! duties: remember the last response for idempotent retransmission, refuse
//! moves that are too long (RANGE), running (BUSY) or latched (ESTOP /
//! FAULT), run the motors of `SimArm` for their ms, stop everything on the
//! e-stop byte or when the host goes silent (watchdog).
//!
//! Time is passed in (wall ms). `speed` scales motion time only: a move of
//! m ms takes m / speed wall ms, while the watchdog stays in wall time.
//!
//! Three ways to run it: [`SimPort`] pumps it in the caller's thread (a
//! `Read + Write` for fast tests on a virtual clock), [`spawn_pty`] runs it
//! in a thread behind a pseudo-terminal (dry runs use the real serial code),
//! and `pickcell sim-device` does the same as a process.

use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tracing::{debug, info, warn};

use crate::arm::MOTORS;
use crate::config::CellConfig;
use crate::link::clock::{Clock, SystemClock};
use crate::link::protocol::{
    self, DeviceState, DoneReason, ErrorCode, Event, HelloInfo, LineReader, OkBody,
    PROTOCOL_VERSION, Request, RequestError, RxItem, SimCountInfo, SimPoseInfo, SimVerb,
    StatusInfo,
};
use crate::link::transport::{TransportError, pty_pair};
use crate::sim::arm::{SimArm, SimCell};
use crate::sim::world::{ScatterOptions, World};

/// The twin integrates motion in steps of at most this much motion time
/// (ms), so that its physics does not depend on `speed` or on the thread's
/// wake-ups.
pub const PHYSICS_STEP_MS: f64 = 2.0;

/// Firmware version the simulator reports.
pub const SIM_FW_VERSION: &str = "sim-0.1.0";

/// Errors of the simulator's plumbing.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("simulated device: speed must be a positive finite number, got {speed}")]
    Speed { speed: f64 },
    #[error("simulated device: cannot start its thread: {0}")]
    Thread(io::Error),
}

/// The device's limits and behaviour.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceConfig {
    pub fw_version: String,
    /// longest accepted on-time (ms)
    pub max_ms: u32,
    /// host silence during a move that trips the watchdog (wall ms)
    pub watchdog_ms: u32,
    /// motion time scale (1 = real time)
    pub speed: f64,
}

impl DeviceConfig {
    pub fn from_cell(cfg: &CellConfig, speed: f64) -> Self {
        DeviceConfig {
            fw_version: SIM_FW_VERSION.into(),
            max_ms: cfg.motors.max_move_ms,
            watchdog_ms: 500,
            speed,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct ActiveMove {
    seq: u8,
    cmd: [i32; MOTORS],
    /// motion ms run so far
    elapsed_ms: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Latch {
    None,
    Estop,
    Fault,
}

/// Counters the `SIM COUNT` verb reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DeviceCounters {
    pub moves: u64,
    pub retransmissions: u64,
    pub naks: u64,
}

/// The simulated device's protocol state machine.
pub struct SimDevice {
    cfg: DeviceConfig,
    cell: Arc<Mutex<SimCell>>,
    reader: LineReader,
    out: Vec<u8>,
    last: Option<(u8, Vec<u8>)>,
    mv: Option<ActiveMove>,
    /// ESTOP / FAULT, kept across [`SimDevice::reboot`] (the firmware keeps
    /// it in EEPROM); only RESET clears it
    latch: Latch,
    /// HELLO seen since the last boot; before it every other request is
    /// refused `ERR 9 NOSESSION`
    session: bool,
    led: bool,
    /// wall ms of the last valid request (watchdog)
    last_request_ms: f64,
    /// wall ms up to which motion has been integrated
    now_ms: f64,
    counters: DeviceCounters,
    /// seqs of the MOVEs executed, in order (for tests of exactly-once)
    executed: Vec<u8>,
    /// wall clock (ms since the Unix epoch) of the last e-stop taken
    estop_unix_ms: Option<u64>,
}

fn lock(cell: &Arc<Mutex<SimCell>>) -> MutexGuard<'_, SimCell> {
    // A panic elsewhere while holding the lock leaves the twin usable.
    cell.lock().unwrap_or_else(|p| p.into_inner())
}

impl SimDevice {
    /// Power up at wall time `now_ms`: motors off, `! BOOT` sent.
    pub fn new(cell: Arc<Mutex<SimCell>>, cfg: DeviceConfig, now_ms: u64) -> Self {
        let mut d = SimDevice {
            cfg,
            cell,
            reader: LineReader::device(),
            out: Vec::new(),
            last: None,
            mv: None,
            latch: Latch::None,
            session: false,
            led: false,
            last_request_ms: now_ms as f64,
            now_ms: now_ms as f64,
            counters: DeviceCounters::default(),
            executed: Vec::new(),
            estop_unix_ms: None,
        };
        d.boot();
        d
    }

    /// `! BOOT` after a `\n` of its own: a line the reset cut off ends
    /// there instead of swallowing the BOOT.
    fn boot(&mut self) {
        self.out.push(b'\n');
        self.event(&Event::Boot {
            protocol: PROTOCOL_VERSION,
            fw_version: self.cfg.fw_version.clone(),
        });
    }

    /// A reset of the microcontroller (brown-out, hardware watchdog): the
    /// motors stop where they are, the last seq is forgotten and so is the
    /// session (until HELLO), `! BOOT` is sent. A latched ESTOP or FAULT
    /// stays latched, as the firmware keeps it in EEPROM. No DONE is sent
    /// for a move that was running.
    pub fn reboot(&mut self, now_ms: u64) {
        self.advance(now_ms as f64);
        self.mv = None;
        self.session = false;
        self.last = None;
        self.reader = LineReader::device();
        self.boot();
    }

    pub fn cell(&self) -> Arc<Mutex<SimCell>> {
        self.cell.clone()
    }
    /// The wall-clock time (ms since the Unix epoch) of the last e-stop
    /// byte the device took, for measuring how fast an e-stop lands.
    pub fn last_estop_unix_ms(&self) -> Option<u64> {
        self.estop_unix_ms
    }

    pub fn counters(&self) -> DeviceCounters {
        self.counters
    }
    /// The seqs of the MOVEs executed, in order.
    pub fn executed_moves(&self) -> &[u8] {
        &self.executed
    }
    pub fn led(&self) -> bool {
        self.led
    }
    pub fn config(&self) -> &DeviceConfig {
        &self.cfg
    }

    pub fn state(&self) -> DeviceState {
        match (self.mv.is_some(), self.latch) {
            (true, _) => DeviceState::Moving,
            (false, Latch::Estop) => DeviceState::Estop,
            (false, Latch::Fault) => DeviceState::Fault,
            (false, Latch::None) => DeviceState::Idle,
        }
    }

    /// Bytes the device has sent since the last call.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    fn event(&mut self, ev: &Event) {
        debug!(event = %ev.body_text(), "sim device event");
        self.out.extend(protocol::encode_event(ev));
    }

    /// Integrate the running move up to wall time `to` (no events).
    fn integrate(&mut self, to: f64) {
        let Some(mv) = self.mv.as_mut() else {
            self.now_ms = self.now_ms.max(to);
            return;
        };
        if to <= self.now_ms {
            return;
        }
        let from_m = mv.elapsed_ms;
        let to_m = from_m + (to - self.now_ms) * self.cfg.speed;
        mv.elapsed_ms = to_m;
        let cmd = mv.cmd;
        let longest = cmd
            .iter()
            .map(|m| f64::from(m.unsigned_abs()))
            .fold(0.0, f64::max);
        let mut cell = lock(&self.cell);
        let SimCell { arm, world } = &mut *cell;
        // The joints move together in steps of at most PHYSICS_STEP_MS of
        // motion, whatever the speed and however late the thread woke, so
        // contacts and stalls come out the same at every speed.
        let mut t = from_m.min(longest);
        let end = to_m.min(longest);
        while t < end {
            let next = (t + PHYSICS_STEP_MS).min(end);
            for (i, &m) in cmd.iter().enumerate() {
                let len = f64::from(m.unsigned_abs());
                let (a, b) = (t.min(len), next.min(len));
                if b > a {
                    arm.drive(world, i, m.signum() as i8, a, b);
                }
            }
            t = next;
        }
        drop(cell);
        self.now_ms = to;
    }

    fn actual(mv: &ActiveMove) -> [i32; MOTORS] {
        let mut a = [0; MOTORS];
        for (o, &m) in a.iter_mut().zip(&mv.cmd) {
            let ran = mv.elapsed_ms.min(f64::from(m.unsigned_abs())).round() as i32;
            *o = ran * m.signum();
        }
        a
    }

    fn end_move(&mut self, why: DoneReason) {
        if let Some(mv) = self.mv.take() {
            let actual_ms = Self::actual(&mv);
            if tracing::enabled!(tracing::Level::TRACE) {
                let c = self.cell.lock().unwrap_or_else(|p| p.into_inner());
                let j = c.true_joints();
                tracing::trace!(
                    seq = mv.seq,
                    tip = ?c.arm.tip_table_cm(),
                    pitch_deg = j.pitch_rad().to_degrees(),
                    joints_deg = ?j.to_deg_array().map(|v| (v * 10.0).round() / 10.0),
                    held = ?c.arm.held().map(|h| h.index),
                    battery = c.arm.battery_factor(),
                    "twin after the move"
                );
            }
            self.event(&Event::Done {
                seq: mv.seq,
                actual_ms,
                why,
            });
        }
    }

    /// Advance to wall time `now`: end moves whose time is up and trip the
    /// watchdog, each at the instant it happens.
    pub fn advance(&mut self, now: f64) {
        loop {
            let Some(mv) = self.mv else {
                self.now_ms = self.now_ms.max(now);
                return;
            };
            let longest = mv.cmd.iter().map(|m| m.unsigned_abs()).max().unwrap_or(0);
            let end_at =
                self.now_ms + (f64::from(longest) - mv.elapsed_ms).max(0.0) / self.cfg.speed;
            let wd_at = self.last_request_ms + f64::from(self.cfg.watchdog_ms);
            let next = end_at.min(wd_at);
            if next > now {
                self.integrate(now);
                return;
            }
            self.integrate(next);
            if end_at <= wd_at {
                if let Some(m) = self.mv.as_mut() {
                    m.elapsed_ms = f64::from(longest);
                }
                self.end_move(DoneReason::Ok);
            } else {
                warn!(
                    "sim device: watchdog: host silent for {} ms",
                    self.cfg.watchdog_ms
                );
                self.latch = Latch::Fault;
                self.event(&Event::Fault("WATCHDOG".into()));
                self.end_move(DoneReason::Watchdog);
            }
        }
    }

    /// Advance time to `now_ms` (call this often; `receive` does it too).
    pub fn poll(&mut self, now_ms: u64) {
        self.advance(now_ms as f64);
    }

    /// Bytes from the host at wall time `now_ms`.
    pub fn receive(&mut self, bytes: &[u8], now_ms: u64) {
        self.advance(now_ms as f64);
        for &b in bytes {
            match self.reader.push(b) {
                None => {}
                Some(RxItem::Estop) => self.estop(),
                Some(RxItem::TooLong) => self.nak(ErrorCode::TooLong),
                Some(RxItem::Line(l)) => self.line(&l),
            }
        }
    }

    fn estop(&mut self) {
        info!("sim device: emergency stop");
        self.estop_unix_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .ok()
            .map(|d| d.as_millis() as u64);
        self.latch = Latch::Estop;
        self.event(&Event::Estop);
        self.end_move(DoneReason::Estop);
    }

    fn nak(&mut self, code: ErrorCode) {
        self.counters.naks += 1;
        self.event(&Event::Nak(code));
    }

    fn line(&mut self, l: &[u8]) {
        match protocol::decode_request(l, self.cfg.max_ms) {
            Err(RequestError::Nak(code)) => self.nak(code),
            Err(RequestError::Err { seq, code }) => {
                if self.retransmission(seq) {
                    return;
                }
                self.respond(seq, protocol::encode_err(seq, code));
            }
            Ok((seq, req)) => {
                self.last_request_ms = self.now_ms;
                if req != Request::Hello && self.retransmission(seq) {
                    return;
                }
                if req != Request::Hello && !self.session {
                    // reset since the last HELLO: this may be a request the
                    // device ran before the reset, retransmitted
                    self.err(seq, ErrorCode::NoSession);
                    return;
                }
                self.execute(seq, req);
            }
        }
    }

    fn retransmission(&mut self, seq: u8) -> bool {
        match &self.last {
            Some((s, line)) if *s == seq => {
                self.counters.retransmissions += 1;
                let line = line.clone();
                self.out.extend(line);
                true
            }
            _ => false,
        }
    }

    fn respond(&mut self, seq: u8, line: Vec<u8>) {
        self.out.extend_from_slice(&line);
        self.last = Some((seq, line));
    }

    fn ok(&mut self, seq: u8, body: OkBody) {
        self.respond(seq, protocol::encode_ok(seq, &body.fields()));
    }

    fn err(&mut self, seq: u8, code: ErrorCode) {
        self.respond(seq, protocol::encode_err(seq, code));
    }

    fn execute(&mut self, seq: u8, req: Request) {
        match req {
            Request::Hello => {
                let body = OkBody::Hello(HelloInfo {
                    protocol: PROTOCOL_VERSION,
                    fw_version: self.cfg.fw_version.clone(),
                    motors: MOTORS as u32,
                    max_ms: self.cfg.max_ms,
                    watchdog_ms: self.cfg.watchdog_ms,
                });
                self.out.extend(protocol::encode_ok(seq, &body.fields()));
                self.last = None;
                self.session = true;
            }
            Request::Ping => self.ok(seq, OkBody::Empty),
            Request::Move(cmd) => match (self.latch, self.mv.is_some()) {
                (Latch::Estop, _) => self.err(seq, ErrorCode::Estop),
                (Latch::Fault, _) => self.err(seq, ErrorCode::Fault),
                (Latch::None, true) => self.err(seq, ErrorCode::Busy),
                (Latch::None, false) => {
                    self.counters.moves += 1;
                    self.executed.push(seq);
                    self.ok(seq, OkBody::Empty);
                    lock(&self.cell).arm.begin_move();
                    self.mv = Some(ActiveMove {
                        seq,
                        cmd,
                        elapsed_ms: 0.0,
                    });
                    // a move of all zeros ends at once
                    self.advance(self.now_ms);
                }
            },
            Request::Stop => {
                self.ok(seq, OkBody::Empty);
                self.end_move(DoneReason::Stopped);
            }
            Request::Status => {
                let remaining_ms = match &self.mv {
                    Some(mv) => {
                        let mut r = [0; MOTORS];
                        for (o, &m) in r.iter_mut().zip(&mv.cmd) {
                            let left = (f64::from(m.unsigned_abs()) - mv.elapsed_ms).max(0.0);
                            *o = left.round() as i32 * m.signum();
                        }
                        r
                    }
                    None => [0; MOTORS],
                };
                let state = self.state();
                self.ok(
                    seq,
                    OkBody::Status(StatusInfo {
                        state,
                        remaining_ms,
                    }),
                );
            }
            Request::Led(on) => {
                self.led = on;
                self.ok(seq, OkBody::Empty);
            }
            Request::Reset => {
                self.latch = Latch::None;
                self.ok(seq, OkBody::Empty);
            }
            Request::Sim(SimVerb::Pose) => {
                let cell = lock(&self.cell);
                let j = cell.arm.true_joints().to_array();
                let tip = cell.arm.tip_table_cm();
                drop(cell);
                let mdeg = |r: f64| (r.to_degrees() * 1000.0).round() as i64;
                let um = |c: f64| (c * 10_000.0).round() as i64;
                self.ok(
                    seq,
                    OkBody::SimPose(SimPoseInfo {
                        joints_mdeg: [mdeg(j[0]), mdeg(j[1]), mdeg(j[2]), mdeg(j[3])],
                        gripper_um: um(j[4]),
                        tip_um: [um(tip[0]), um(tip[1]), um(tip[2])],
                    }),
                );
            }
            Request::Sim(SimVerb::Count) => {
                let c = self.counters;
                self.ok(
                    seq,
                    OkBody::SimCount(SimCountInfo {
                        moves: c.moves,
                        retransmissions: c.retransmissions,
                        naks: c.naks,
                    }),
                );
            }
        }
    }
}

/// A new twin for a cell: true parameters and the table's objects both
/// drawn from `seed`.
pub fn new_cell(cfg: &CellConfig, seed: u64) -> Arc<Mutex<SimCell>> {
    let arm = SimArm::new(cfg, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x05EE_D0F7_AB1E);
    let world = World::scatter(cfg, &ScatterOptions::default(), &mut rng);
    Arc::new(Mutex::new(SimCell::new(arm, world)))
}

// ------------------------------------------------------------ in-process

/// The device as a `Read + Write` in the caller's thread: writes are fed to
/// it, reads advance it to the clock's time and return what it sent. With a
/// virtual clock, tests of hours of moves run in milliseconds.
pub struct SimPort<C: Clock> {
    dev: Arc<Mutex<SimDevice>>,
    clock: C,
    pending: VecDeque<u8>,
}

impl<C: Clock> SimPort<C> {
    pub fn new(dev: Arc<Mutex<SimDevice>>, clock: C) -> Self {
        SimPort {
            dev,
            clock,
            pending: VecDeque::new(),
        }
    }
    pub fn device(&self) -> Arc<Mutex<SimDevice>> {
        self.dev.clone()
    }
}

fn lock_dev(d: &Arc<Mutex<SimDevice>>) -> MutexGuard<'_, SimDevice> {
    d.lock().unwrap_or_else(|p| p.into_inner())
}

impl<C: Clock> Read for SimPort<C> {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        if self.pending.is_empty() {
            let mut d = lock_dev(&self.dev);
            d.poll(self.clock.now_ms());
            self.pending.extend(d.take_output());
        }
        if self.pending.is_empty() {
            return Err(io::Error::new(io::ErrorKind::WouldBlock, "no data"));
        }
        let n = out.len().min(self.pending.len());
        for (o, b) in out.iter_mut().zip(self.pending.drain(..n)) {
            *o = b;
        }
        Ok(n)
    }
}

impl<C: Clock> Write for SimPort<C> {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        lock_dev(&self.dev).receive(data, self.clock.now_ms());
        Ok(data.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

// ------------------------------------------------------------------- pty

/// A simulated device running in a thread behind a pseudo-terminal. The
/// thread stops when this is dropped.
pub struct SimHandle {
    /// the pty a host opens (e.g. with `link::transport::open_serial`)
    pub path: PathBuf,
    /// the twin: true arm state and the table, for the simulated camera
    pub cell: Arc<Mutex<SimCell>>,
    /// the device, for tests and measurement
    pub device: Arc<Mutex<SimDevice>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl SimHandle {
    /// Stop the device thread and wait for it.
    pub fn stop(mut self) {
        self.shutdown();
    }
    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Start a simulated device for `cfg` (twin drawn from `seed`) on a new
/// pseudo-terminal, with motion `speed` times real time.
pub fn spawn_pty(cfg: &CellConfig, seed: u64, speed: f64) -> Result<SimHandle, SimError> {
    spawn_pty_with(new_cell(cfg, seed), DeviceConfig::from_cell(cfg, speed))
}

/// Start a simulated device on a twin you built.
pub fn spawn_pty_with(
    cell: Arc<Mutex<SimCell>>,
    dcfg: DeviceConfig,
) -> Result<SimHandle, SimError> {
    if !(dcfg.speed.is_finite() && dcfg.speed > 0.0) {
        return Err(SimError::Speed { speed: dcfg.speed });
    }
    let pair = pty_pair()?;
    let clock = SystemClock::new();
    let device = Arc::new(Mutex::new(SimDevice::new(
        cell.clone(),
        dcfg,
        clock.now_ms(),
    )));
    let stop = Arc::new(AtomicBool::new(false));
    let path = pair.path.clone();
    let thread = {
        let device = device.clone();
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("sim-device".into())
            .spawn(move || serve(pair, device, clock, stop))
            .map_err(SimError::Thread)?
    };
    Ok(SimHandle {
        path,
        cell,
        device,
        stop,
        thread: Some(thread),
    })
}

fn serve(
    pair: crate::link::transport::PtyPair,
    device: Arc<Mutex<SimDevice>>,
    clock: SystemClock,
    stop: Arc<AtomicBool>,
) {
    use serialport::SerialPort;
    let crate::link::transport::PtyPair {
        mut master,
        slave_keepalive,
        ..
    } = pair;
    let _ = master.set_timeout(std::time::Duration::from_millis(1));
    let mut buf = [0u8; 256];
    while !stop.load(Ordering::SeqCst) {
        let got = match master.read(&mut buf) {
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut
                        | io::ErrorKind::WouldBlock
                        | io::ErrorKind::Interrupted
                ) =>
            {
                0
            }
            Err(e) => {
                debug!("sim device: pty read: {e}");
                clock.sleep_ms(2);
                0
            }
        };
        let out = {
            let mut d = lock_dev(&device);
            if got > 0 {
                d.receive(&buf[..got], clock.now_ms());
            } else {
                d.poll(clock.now_ms());
            }
            d.take_output()
        };
        if !out.is_empty()
            && let Err(e) = master.write_all(&out)
        {
            debug!("sim device: pty write: {e}");
        }
    }
    drop(slave_keepalive);
}
