//! `ArmLink`: the host's side of PROTOCOL.md over any byte transport.
//!
//! It does the `HELLO` handshake (protocol version, motor count, limits),
//! stop-and-wait delivery with seq numbers and retransmission on timeout or
//! NAK, the `PING` heartbeat while a move runs, `MOVE` until its `DONE`, and
//! turns events into state: `ESTOP` and `FAULT` latch, and a `BOOT` in the
//! middle of a session means the device reset, so the arm's position is no
//! longer known. Time comes from an injected [`Clock`], so all of this is
//! tested against the simulated device on a virtual clock.

use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use tracing::{debug, warn};

use super::clock::Clock;
use super::protocol::{
    self, DeviceLine, DoneReason, ErrorCode, Event, HelloInfo, LineReader, MOTORS, OkBody,
    PROTOCOL_VERSION, Reply, Request, RxItem, StatusInfo, Verb,
};
#[cfg(feature = "sim")]
use super::protocol::{SimCountInfo, SimPoseInfo, SimVerb};
use crate::config::SerialConfig;

/// Link timing and retry settings.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkOptions {
    /// wait for a response this long, plus the line's time on the wire (ms)
    pub response_timeout_ms: u64,
    /// retransmissions of one request before a link fault
    pub retries: u32,
    /// wait for a move's DONE this long past its commanded time (ms)
    pub done_margin_ms: u64,
    /// line rate, for the wire time of a request and its response (baud)
    pub baud: u32,
    /// how long to wait between reads when nothing arrived (ms)
    pub poll_ms: u64,
}

impl LinkOptions {
    pub fn from_config(s: &SerialConfig) -> Self {
        LinkOptions {
            response_timeout_ms: s.response_timeout_ms,
            retries: s.retries,
            done_margin_ms: s.done_timeout_margin_ms,
            baud: s.baud,
            poll_ms: 1,
        }
    }

    /// Wire time of a request and its response, both at the longest line (ms).
    pub fn line_time_ms(&self) -> u64 {
        let bits = 2 * protocol::MAX_LINE_BYTES as u64 * 10;
        (bits * 1000).div_ceil(u64::from(self.baud.max(1)))
    }
}

impl Default for LinkOptions {
    fn default() -> Self {
        LinkOptions {
            response_timeout_ms: 50,
            retries: 5,
            done_margin_ms: 2000,
            baud: 115_200,
            poll_ms: 1,
        }
    }
}

/// The fault name [`ArmLink::fault`] gives for a device found latched in
/// FAULT by `hello` when this link did not see the fault's event.
pub const LATCHED_FAULT: &str = "LATCHED";

/// How long [`ArmLink::connect`] keeps asking a freshly opened device (ms).
pub const CONNECT_WAIT_MS: u64 = 3000;

/// What `HELLO` told about the device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceInfo {
    pub fw_version: String,
    pub protocol: u32,
    /// longest motor on-time the device accepts (ms)
    pub max_ms: u32,
    /// the device's watchdog (ms); the heartbeat runs at a quarter of it
    pub watchdog_ms: u32,
}

/// How a move ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MoveOutcome {
    /// signed ms each motor actually ran, as the device reported
    pub actual_ms: [i32; MOTORS],
    pub why: DoneReason,
    /// true when the `DONE` line was lost and the outcome was inferred from
    /// `STATUS` (the device was `IDLE`, not latched, and no `STOP` was sent,
    /// so every motor ran its commanded time)
    pub inferred: bool,
}

/// A move that was accepted and has not been waited for yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MoveTicket {
    pub seq: u8,
    pub cmd: [i32; MOTORS],
    /// when the device accepted it (link clock, ms)
    pub started_ms: u64,
}

/// Everything that can go wrong on the link. Each names what the operator
/// needs: the port, the request, the device's code.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("{port}: {source}")]
    Io {
        port: String,
        #[source]
        source: io::Error,
    },
    #[error("{port}: no response to {verb} after {retries} retransmissions (link fault)")]
    LinkFault {
        port: String,
        verb: &'static str,
        retries: u32,
        /// the last NAK the device sent, if that was why
        last_nak: Option<ErrorCode>,
    },
    #[error("{port}: move @{seq} did not report DONE within {waited_ms} ms")]
    Timeout {
        port: String,
        seq: u8,
        waited_ms: u64,
    },
    #[error("{port}: device refused {verb}: ERR {code}")]
    DeviceError {
        port: String,
        verb: &'static str,
        code: ErrorCode,
    },
    #[error("{port}: the device is in emergency stop (send RESET to clear it)")]
    Estop { port: String },
    #[error("{port}: the device has a latched fault{} (send RESET to clear it)", name.as_ref().map(|n| format!(" {n}")).unwrap_or_default())]
    Fault { port: String, name: Option<String> },
    #[error(
        "{port}: the device reset (BOOT) during the session: the arm's position is no longer known; HELLO again and re-home"
    )]
    DeviceReset { port: String },
    #[error("{port}: the device speaks protocol {got}, this pickcell speaks {want}")]
    ProtocolVersion { port: String, got: u32, want: u32 },
    #[error("{port}: unexpected HELLO answer: {reason}")]
    BadHello { port: String, reason: String },
    #[error("{port}: no session: send HELLO first")]
    NotConnected { port: String },
    #[error("{port}: stopped by the operator (Stop): no move is started until Start")]
    Interrupted { port: String },
    #[error("{port}: {motor} on-time {ms} ms is more than the device's max {max_ms} ms")]
    Range {
        port: String,
        motor: &'static str,
        ms: i32,
        max_ms: u32,
    },
}

/// Counters of the link's work, for reports and tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    pub requests: u64,
    pub retransmissions: u64,
    pub naks: u64,
    /// lines that could not be decoded (dropped)
    pub bad_lines: u64,
    /// responses whose seq was not the one waited for (dropped)
    pub stale: u64,
    pub heartbeats: u64,
    /// DONE lines lost and inferred from STATUS
    pub inferred_dones: u64,
}

/// The host's side of the link.
pub struct ArmLink<T: Read + Write, C: Clock> {
    port: T,
    clock: C,
    port_name: String,
    opts: LinkOptions,
    seq: u8,
    reader: LineReader,
    /// decoded device lines not consumed yet
    inbox: VecDeque<DeviceLine>,
    info: Option<DeviceInfo>,
    /// DONE events seen, by move seq
    dones: VecDeque<(u8, [i32; MOTORS], DoneReason)>,
    /// events seen since the caller last took them
    events: Vec<Event>,
    estop_latched: bool,
    fault: Option<String>,
    position_known: bool,
    /// seq of the last MOVE the device accepted
    last_move: Option<u8>,
    /// seq of the move that was running when STOP was sent
    stop_sent_for: Option<u8>,
    /// the session ended on a failure of the link (an I/O error, a link
    /// fault), not on a reset of the device: `motors_off` writes blind
    link_failed: bool,
    stats: LinkStats,
    /// set from another thread (the console's Stop): the running move is
    /// stopped and no new one starts while it stays set
    interrupt: Option<Arc<AtomicBool>>,
}

fn no_data(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

impl<T: Read + Write, C: Clock> ArmLink<T, C> {
    /// A link over `port` (named `port_name` in errors). Nothing is sent
    /// until [`ArmLink::hello`].
    pub fn new(port: T, clock: C, port_name: impl Into<String>, opts: LinkOptions) -> Self {
        let seed = (clock.now_ms() & 0xFF) as u8;
        ArmLink {
            port,
            clock,
            port_name: port_name.into(),
            opts,
            seq: seed,
            reader: LineReader::host(),
            inbox: VecDeque::new(),
            info: None,
            dones: VecDeque::new(),
            events: Vec::new(),
            estop_latched: false,
            fault: None,
            position_known: false,
            last_move: None,
            stop_sent_for: None,
            link_failed: false,
            stats: LinkStats::default(),
            interrupt: None,
        }
    }

    /// Let another thread stop motion through `flag`: while it is set the
    /// running move is sent STOP (it ends `DONE ... STOPPED`) and
    /// [`ArmLink::start_move`] refuses every new move.
    pub fn set_interrupt(&mut self, flag: Arc<AtomicBool>) {
        self.interrupt = Some(flag);
    }

    fn interrupted(&self) -> bool {
        self.interrupt
            .as_ref()
            .is_some_and(|f| f.load(Ordering::SeqCst))
    }

    pub fn port_name(&self) -> &str {
        &self.port_name
    }
    pub fn info(&self) -> Option<&DeviceInfo> {
        self.info.as_ref()
    }
    pub fn stats(&self) -> LinkStats {
        self.stats
    }
    pub fn clock(&self) -> &C {
        &self.clock
    }
    pub fn transport(&self) -> &T {
        &self.port
    }
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.port
    }
    /// The events seen since the last call (DONE, ESTOP, FAULT, BOOT, NAK).
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }
    /// Whether the arm's position is known. A new link does not know it;
    /// the caller says so with [`ArmLink::set_position_known`] (after homing);
    /// a device reset, a lost connection or a move without DONE forget it.
    pub fn position_known(&self) -> bool {
        self.position_known
    }
    pub fn set_position_known(&mut self) {
        self.position_known = true;
    }
    pub fn estop_latched(&self) -> bool {
        self.estop_latched
    }
    pub fn fault(&self) -> Option<&str> {
        self.fault.as_deref()
    }

    fn io_err(&mut self, source: io::Error) -> LinkError {
        self.info = None;
        self.link_failed = true;
        self.position_known = false;
        LinkError::Io {
            port: self.port_name.clone(),
            source,
        }
    }

    fn next_seq(&mut self) -> u8 {
        self.seq = self.seq.wrapping_add(1);
        self.seq
    }

    fn write_bytes(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        crate::record::line(crate::record::Topic::LinkOut, bytes);
        self.port.write_all(bytes).map_err(|e| self.io_err(e))
    }

    /// Read what is there (one read), decode it into the inbox. Returns
    /// whether anything arrived.
    fn pump(&mut self) -> Result<bool, LinkError> {
        let mut buf = [0u8; 256];
        let n = match self.port.read(&mut buf) {
            Ok(n) => n,
            Err(e) if no_data(&e) => 0,
            Err(e) => return Err(self.io_err(e)),
        };
        for &b in &buf[..n] {
            match self.reader.push(b) {
                Some(RxItem::Line(l)) => {
                    crate::record::line(crate::record::Topic::LinkIn, &l);
                    match protocol::decode_device_line(&l) {
                        Ok(line) => self.inbox.push_back(line),
                        Err(e) => {
                            self.stats.bad_lines += 1;
                            debug!(port = %self.port_name, line = %protocol::escape(&l), code = %e.code, "dropped a device line");
                        }
                    }
                }
                Some(RxItem::TooLong) => self.stats.bad_lines += 1,
                Some(RxItem::Estop) | None => {}
            }
        }
        Ok(n > 0)
    }

    /// Handle an event; a BOOT during a session ends it.
    fn on_event(&mut self, ev: Event) -> Result<(), LinkError> {
        match &ev {
            Event::Done {
                seq,
                actual_ms,
                why,
            } => self.dones.push_back((*seq, *actual_ms, *why)),
            Event::Estop => self.estop_latched = true,
            Event::Fault(name) => {
                warn!(port = %self.port_name, fault = %name, "device fault latched");
                self.fault = Some(name.clone());
            }
            Event::Nak(_) => self.stats.naks += 1,
            Event::Boot { .. } => {
                // A latch survives a reset of the device (PROTOCOL.md: only
                // RESET clears it; the firmware keeps it in EEPROM), so it
                // is not forgotten here; `hello` asks the device.
                self.dones.clear();
                if self.info.take().is_some() {
                    self.position_known = false;
                    self.events.push(ev);
                    warn!(port = %self.port_name, "device reset (BOOT) mid-session");
                    return Err(LinkError::DeviceReset {
                        port: self.port_name.clone(),
                    });
                }
            }
        }
        self.events.push(ev);
        Ok(())
    }

    /// Take in what the device sent before a MOVE goes out, so that a `BOOT`
    /// already waiting (the device reset while no move ran, e.g. while the
    /// host looked at the table) ends the session before the MOVE reaches
    /// the rebooted device.
    /// Replies waiting here answer earlier requests (stale); a `NAK` here is
    /// about an earlier line, not the one about to go out.
    fn take_in_before_sending(&mut self) -> Result<(), LinkError> {
        while self.pump()? {}
        while let Some(line) = self.inbox.pop_front() {
            match line {
                DeviceLine::Reply(_) => self.stats.stale += 1,
                DeviceLine::Event(ev) => self.on_event(ev)?,
            }
        }
        Ok(())
    }

    /// Send a request and wait for its response, retransmitting on timeout
    /// or NAK. `ERR` responses become errors. Low level: most callers want
    /// the named methods.
    pub fn request(&mut self, req: &Request) -> Result<OkBody, LinkError> {
        let verb = req.verb();
        if verb != Verb::Hello && self.info.is_none() {
            return Err(LinkError::NotConnected {
                port: self.port_name.clone(),
            });
        }
        if verb == Verb::Move {
            // only a MOVE can do harm on a device that reset unseen; other
            // requests see a BOOT in their wait, without this read's delay
            self.take_in_before_sending()?;
        }
        let seq = self.next_seq();
        let line = protocol::encode_request(seq, req);
        self.stats.requests += 1;
        let timeout = self.opts.response_timeout_ms + self.opts.line_time_ms();
        let mut last_nak = None;
        for attempt in 0..=self.opts.retries {
            if attempt > 0 {
                self.stats.retransmissions += 1;
                debug!(port = %self.port_name, seq, attempt, "retransmitting");
            }
            self.write_bytes(&line)?;
            let deadline = self.clock.now_ms() + timeout;
            'wait: loop {
                while let Some(line) = self.inbox.pop_front() {
                    match line {
                        DeviceLine::Reply(r) if r.seq() == seq => {
                            return self.finish(verb, r);
                        }
                        DeviceLine::Reply(_) => self.stats.stale += 1,
                        DeviceLine::Event(ev) => {
                            if let Event::Nak(c) = ev {
                                last_nak = Some(c);
                                self.on_event(ev)?;
                                break 'wait;
                            }
                            self.on_event(ev)?;
                        }
                    }
                }
                if self.clock.now_ms() >= deadline {
                    break 'wait;
                }
                if !self.pump()? {
                    self.clock.sleep_ms(self.opts.poll_ms);
                }
            }
        }
        self.link_failed = true;
        Err(LinkError::LinkFault {
            port: self.port_name.clone(),
            verb: verb.name(),
            retries: self.opts.retries,
            last_nak,
        })
    }

    fn finish(&mut self, verb: Verb, r: Reply) -> Result<OkBody, LinkError> {
        let port = self.port_name.clone();
        match r {
            Reply::Ok { fields, .. } => {
                OkBody::parse(verb, &fields).map_err(|code| LinkError::DeviceError {
                    port,
                    verb: verb.name(),
                    code,
                })
            }
            Reply::Err { code, .. } => Err(match code {
                ErrorCode::Estop => {
                    self.estop_latched = true;
                    LinkError::Estop { port }
                }
                ErrorCode::Fault => LinkError::Fault {
                    port,
                    name: self.fault.clone(),
                },
                // The device reset since our HELLO and its BOOT was lost
                // (e.g. merged into a line the reset cut off): nothing ran.
                ErrorCode::NoSession if verb != Verb::Hello => {
                    warn!(port = %self.port_name, verb = verb.name(), "device refused NOSESSION: it reset unseen");
                    self.info = None;
                    self.position_known = false;
                    LinkError::DeviceReset { port }
                }
                code => LinkError::DeviceError {
                    port,
                    verb: verb.name(),
                    code,
                },
            }),
        }
    }

    /// HELLO right after opening a port, retried for up to `wait_ms`: an
    /// Arduino Uno resets when its port opens and its bootloader takes 0.5 -
    /// 2 s before the firmware answers, longer than one HELLO's retries.
    pub fn connect(&mut self, wait_ms: u64) -> Result<DeviceInfo, LinkError> {
        let t0 = self.clock.now_ms();
        loop {
            match self.hello() {
                Err(LinkError::LinkFault { .. }) if self.clock.now_ms() - t0 < wait_ms => {
                    debug!(port = %self.port_name, "no HELLO answer yet; the board may be booting");
                }
                other => return other,
            }
        }
    }

    /// The handshake. Checks the protocol version, 5 motors and sane limits,
    /// starts a session, and asks `STATUS`: a device latched in ESTOP or
    /// FAULT (a latch survives resets) is reported by
    /// [`ArmLink::estop_latched`] / [`ArmLink::fault`] (the fault's name is
    /// [`LATCHED_FAULT`] when this link did not see it latch).
    pub fn hello(&mut self) -> Result<DeviceInfo, LinkError> {
        // Drop what is already queued: lines from before this session.
        self.info = None;
        while self.pump()? {}
        self.inbox.clear();
        self.dones.clear();
        let body = self.request(&Request::Hello)?;
        let OkBody::Hello(HelloInfo {
            protocol,
            fw_version,
            motors,
            max_ms,
            watchdog_ms,
        }) = body
        else {
            return Err(LinkError::BadHello {
                port: self.port_name.clone(),
                reason: "not a HELLO response".into(),
            });
        };
        if protocol != PROTOCOL_VERSION {
            return Err(LinkError::ProtocolVersion {
                port: self.port_name.clone(),
                got: protocol,
                want: PROTOCOL_VERSION,
            });
        }
        if motors as usize != MOTORS {
            return Err(LinkError::BadHello {
                port: self.port_name.clone(),
                reason: format!("{motors} motors, pickcell drives {MOTORS}"),
            });
        }
        if watchdog_ms < 30 {
            return Err(LinkError::BadHello {
                port: self.port_name.clone(),
                reason: format!("watchdog {watchdog_ms} ms is too short to keep alive"),
            });
        }
        let info = DeviceInfo {
            fw_version,
            protocol,
            max_ms,
            watchdog_ms,
        };
        self.info = Some(info.clone());
        self.link_failed = false;
        // A latch survives resets of the device: ask whether it is latched
        // rather than assume it is not.
        let st = self.status()?;
        self.estop_latched = st.state == protocol::DeviceState::Estop;
        self.fault = if st.state == protocol::DeviceState::Fault {
            Some(self.fault.take().unwrap_or_else(|| LATCHED_FAULT.into()))
        } else {
            None
        };
        if self.estop_latched || self.fault.is_some() {
            warn!(port = %self.port_name, state = ?st.state, "device is latched: RESET clears it");
        }
        Ok(info)
    }

    fn heartbeat_ms(&self) -> u64 {
        self.info
            .as_ref()
            .map(|i| u64::from(i.watchdog_ms) / 4)
            .unwrap_or(100)
            .max(1)
    }

    /// Check a command against the device's max and send it; returns when
    /// the device has accepted it (`OK`), not when it ends.
    pub fn start_move(&mut self, cmd: [i32; MOTORS]) -> Result<MoveTicket, LinkError> {
        let Some(info) = self.info.as_ref() else {
            return Err(LinkError::NotConnected {
                port: self.port_name.clone(),
            });
        };
        let max_ms = info.max_ms;
        if self.interrupted() {
            return Err(LinkError::Interrupted {
                port: self.port_name.clone(),
            });
        }
        for (i, &ms) in cmd.iter().enumerate() {
            if ms.unsigned_abs() > max_ms {
                return Err(LinkError::Range {
                    port: self.port_name.clone(),
                    motor: crate::config::MOTOR_NAMES[i],
                    ms,
                    max_ms,
                });
            }
        }
        self.request(&Request::Move(cmd))?;
        // A DONE taken in so far ended an earlier move (the device sends
        // the new move's DONE after its OK): one nobody waited for (e.g. a
        // move stopped during error recovery) must not finish this move
        // once the seqs wrap.
        self.dones.clear();
        // a new move: no STOP has been sent for it
        self.last_move = Some(self.seq);
        self.stop_sent_for = None;
        Ok(MoveTicket {
            seq: self.seq,
            cmd,
            started_ms: self.clock.now_ms(),
        })
    }

    fn take_done(&mut self, seq: u8) -> Option<([i32; MOTORS], DoneReason)> {
        let i = self.dones.iter().position(|d| d.0 == seq)?;
        self.dones.remove(i).map(|d| (d.1, d.2))
    }

    /// Wait for a started move's `DONE`, sending `PING` every watchdog/4.
    /// If the move is overdue, `STATUS` tells whether its `DONE` was lost.
    pub fn wait_move(&mut self, t: MoveTicket) -> Result<MoveOutcome, LinkError> {
        let longest = t.cmd.iter().map(|m| m.unsigned_abs()).max().unwrap_or(0) as u64;
        let grace = 3 * (self.opts.response_timeout_ms + self.opts.line_time_ms());
        let overdue_at = t.started_ms + longest + grace;
        let give_up_at = t.started_ms + longest + self.opts.done_margin_ms.max(grace);
        let hb = self.heartbeat_ms();
        let mut last_sent = self.clock.now_ms();
        let mut next_status = overdue_at;
        loop {
            // events already queued
            while let Some(line) = self.inbox.pop_front() {
                match line {
                    DeviceLine::Reply(_) => self.stats.stale += 1,
                    DeviceLine::Event(ev) => self.on_event(ev)?,
                }
            }
            if let Some((actual_ms, why)) = self.take_done(t.seq) {
                if self.stop_sent_for == Some(t.seq) {
                    self.stop_sent_for = None;
                }
                return Ok(MoveOutcome {
                    actual_ms,
                    why,
                    inferred: false,
                });
            }
            if self.interrupted() && self.stop_sent_for != Some(t.seq) {
                self.stop()?;
                last_sent = self.clock.now_ms();
                continue;
            }
            let now = self.clock.now_ms();
            if now >= give_up_at {
                self.position_known = false;
                return Err(LinkError::Timeout {
                    port: self.port_name.clone(),
                    seq: t.seq,
                    waited_ms: now - t.started_ms,
                });
            }
            if now >= next_status {
                let st = self.status()?;
                last_sent = self.clock.now_ms();
                next_status = last_sent + grace;
                // a DONE may have come in before the STATUS answer
                if let Some((actual_ms, why)) = self.take_done(t.seq) {
                    return Ok(MoveOutcome {
                        actual_ms,
                        why,
                        inferred: false,
                    });
                }
                if st.state == protocol::DeviceState::Idle && self.stop_sent_for != Some(t.seq) {
                    self.stats.inferred_dones += 1;
                    warn!(port = %self.port_name, seq = t.seq, "DONE lost; device idle: the move ran in full");
                    return Ok(MoveOutcome {
                        actual_ms: t.cmd,
                        why: DoneReason::Ok,
                        inferred: true,
                    });
                }
                // latched and the DONE lost: how far the motors ran is unknown
                let port = self.port_name.clone();
                match st.state {
                    protocol::DeviceState::Estop => {
                        self.position_known = false;
                        self.estop_latched = true;
                        return Err(LinkError::Estop { port });
                    }
                    protocol::DeviceState::Fault => {
                        self.position_known = false;
                        return Err(LinkError::Fault {
                            port,
                            name: self.fault.clone(),
                        });
                    }
                    _ => {}
                }
                continue;
            }
            if now >= last_sent + hb {
                self.stats.heartbeats += 1;
                self.request(&Request::Ping)?;
                last_sent = self.clock.now_ms();
                continue;
            }
            if !self.pump()? {
                self.clock.sleep_ms(self.opts.poll_ms);
            }
        }
    }

    /// Run one move and wait for it to end.
    pub fn move_and_wait(&mut self, cmd: [i32; MOTORS]) -> Result<MoveOutcome, LinkError> {
        let t = self.start_move(cmd)?;
        self.wait_move(t)
    }

    /// All motors off now; a running move ends with `DONE ... STOPPED`.
    pub fn stop(&mut self) -> Result<(), LinkError> {
        // the move's seq, not the last request's (a heartbeat PING's)
        self.stop_sent_for = self.last_move;
        self.request(&Request::Stop).map(|_| ())
    }

    /// The cell's "motors off": `STOP` in the session; if the link has
    /// failed (an I/O error, a link fault, no session after one), the
    /// best-effort [`ArmLink::motors_off_best_effort`] instead. A session
    /// ended by a reset of the device (`BOOT`) is not a failed link: the
    /// reset stopped the motors, and nothing is written blind. Returns the
    /// `STOP`'s error, if any.
    pub fn motors_off(&mut self) -> Result<(), LinkError> {
        let r = self.stop();
        let blind = match &r {
            Err(LinkError::Io { .. } | LinkError::LinkFault { .. }) => true,
            Err(LinkError::NotConnected { .. }) => self.link_failed,
            _ => false,
        };
        if let (true, Err(e)) = (blind, &r) {
            warn!(port = %self.port_name, error = %e, "STOP failed: writing STOP and the e-stop byte blind");
            self.motors_off_best_effort();
        }
        r
    }

    /// Best effort, for a link that is given up: writes a `STOP` line (after
    /// a `\n` that ends any partial line) and then the e-stop byte 0x18,
    /// ignoring every error, with or without a session, reading nothing.
    /// A device that hears either stops its motors; the e-stop byte latches
    /// ESTOP until `RESET`. Returns whether both writes went out.
    pub fn motors_off_best_effort(&mut self) -> bool {
        let seq = self.next_seq();
        let mut line = vec![b'\n'];
        line.extend(protocol::encode_request(seq, &Request::Stop));
        let stop_ok = self.port.write_all(&line).is_ok();
        let estop_ok = self.port.write_all(&[protocol::ESTOP_BYTE]).is_ok();
        let flushed = self.port.flush().is_ok();
        self.position_known = false;
        stop_ok && estop_ok && flushed
    }

    /// Emergency stop: the 0x18 byte, repeated until the device confirms
    /// with `! ESTOP` (or the retries run out).
    pub fn estop(&mut self) -> Result<(), LinkError> {
        let timeout = self.opts.response_timeout_ms + self.opts.line_time_ms();
        self.estop_latched = false;
        for attempt in 0..=self.opts.retries {
            if attempt > 0 {
                self.stats.retransmissions += 1;
            }
            self.write_bytes(&[protocol::ESTOP_BYTE])?;
            let deadline = self.clock.now_ms() + timeout;
            loop {
                while let Some(line) = self.inbox.pop_front() {
                    match line {
                        DeviceLine::Reply(_) => self.stats.stale += 1,
                        DeviceLine::Event(ev) => self.on_event(ev)?,
                    }
                }
                if self.estop_latched {
                    return Ok(());
                }
                if self.clock.now_ms() >= deadline {
                    break;
                }
                if !self.pump()? {
                    self.clock.sleep_ms(self.opts.poll_ms);
                }
            }
        }
        self.link_failed = true;
        Err(LinkError::LinkFault {
            port: self.port_name.clone(),
            verb: "ESTOP",
            retries: self.opts.retries,
            last_nak: None,
        })
    }

    pub fn status(&mut self) -> Result<StatusInfo, LinkError> {
        match self.request(&Request::Status)? {
            OkBody::Status(s) => Ok(s),
            _ => Err(self.shape_err(Verb::Status)),
        }
    }

    pub fn ping(&mut self) -> Result<(), LinkError> {
        self.request(&Request::Ping).map(|_| ())
    }

    pub fn led(&mut self, on: bool) -> Result<(), LinkError> {
        self.request(&Request::Led(on)).map(|_| ())
    }

    /// Clear a latched ESTOP or FAULT; motors stay off.
    pub fn reset(&mut self) -> Result<(), LinkError> {
        self.request(&Request::Reset)?;
        self.estop_latched = false;
        self.fault = None;
        Ok(())
    }

    /// SIMULATOR ONLY (`SIM POSE`): the twin's true pose. A real device
    /// answers `ERR 3 UNKNOWN`; no real-hardware code path calls this, and a
    /// build without the `sim` feature has no such method.
    #[cfg(feature = "sim")]
    pub fn sim_pose(&mut self) -> Result<SimPoseInfo, LinkError> {
        match self.request(&Request::Sim(SimVerb::Pose))? {
            OkBody::SimPose(p) => Ok(p),
            _ => Err(self.shape_err(Verb::SimPose)),
        }
    }

    /// SIMULATOR ONLY (`SIM COUNT`): moves executed, retransmissions, NAKs.
    #[cfg(feature = "sim")]
    pub fn sim_count(&mut self) -> Result<SimCountInfo, LinkError> {
        match self.request(&Request::Sim(SimVerb::Count))? {
            OkBody::SimCount(c) => Ok(c),
            _ => Err(self.shape_err(Verb::SimCount)),
        }
    }

    fn shape_err(&self, verb: Verb) -> LinkError {
        LinkError::DeviceError {
            port: self.port_name.clone(),
            verb: verb.name(),
            code: ErrorCode::Syntax,
        }
    }
}

/// The host's link over a serial port (real, or a simulated device's pty).
pub type SerialLink = ArmLink<serialport::TTYPort, super::clock::SystemClock>;

/// Why a device could not be opened and greeted.
#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    #[error(transparent)]
    Transport(#[from] super::transport::TransportError),
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// HELLO over an opened port (waiting for a booting board, see [`ArmLink::connect`]).
pub fn connect_tty(
    tty: serialport::TTYPort,
    port: &str,
    serial: &crate::config::SerialConfig,
) -> Result<SerialLink, LinkError> {
    let mut link = ArmLink::new(
        tty,
        super::clock::SystemClock::new(),
        port.to_string(),
        LinkOptions::from_config(serial),
    );
    link.connect(CONNECT_WAIT_MS)?;
    Ok(link)
}

/// Open `port` exclusively at the configured baud and greet the device.
pub fn connect_serial(
    port: &str,
    serial: &crate::config::SerialConfig,
) -> Result<SerialLink, ConnectError> {
    let tty = super::transport::open_serial(port, serial.baud, 2)?;
    Ok(connect_tty(tty, port, serial)?)
}
