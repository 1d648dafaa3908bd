//! The wire codec of PROTOCOL.md, version 1: frames, CRC, requests,
//! responses, events and error codes as typed values, encoded and decoded.
//!
//! It exists once, here, and both ends written in Rust use it: the host's
//! [`crate::link::client::ArmLink`] and the simulated device
//! (`sim::device`). The firmware is the independent second
//! implementation; both are held to `tests/vectors/protocol.txt`.
//!
//! Pure: no I/O, no clock, and no byte sequence makes it panic. The order of
//! checks (length, CRC, seq, verb, field syntax, ranges) is that of
//! `docs/protocol.md`.

use std::fmt;

use crc::{CRC_16_IBM_3740, Crc};

/// Protocol version spoken here (the `1` of `PICKCELL 1`).
pub const PROTOCOL_VERSION: u32 = 1;
/// Motors in a `MOVE` (base, shoulder, elbow, wrist, gripper).
pub const MOTORS: usize = 5;
/// Longest line on the wire, including its `\n` (bytes).
pub const MAX_LINE_BYTES: usize = 96;
/// Longest line body before the `\n` (bytes).
pub const MAX_BODY_BYTES: usize = MAX_LINE_BYTES - 1;
/// The real-time emergency-stop byte (Ctrl-X).
pub const ESTOP_BYTE: u8 = 0x18;
/// The protocol's name in `HELLO` and `BOOT`.
pub const MAGIC: &str = "PICKCELL";

/// CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0).
pub const CRC16: Crc<u16> = Crc::<u16>::new(&CRC_16_IBM_3740);

/// CRC-16/CCITT-FALSE of `bytes`.
pub fn crc16(bytes: &[u8]) -> u16 {
    CRC16.checksum(bytes)
}

/// Error codes of PROTOCOL.md, with their wire numbers and names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorCode {
    Crc = 1,
    Syntax = 2,
    Unknown = 3,
    Range = 4,
    Busy = 5,
    Estop = 6,
    Fault = 7,
    TooLong = 8,
    /// pickcell: a request other than `HELLO` after a reset, before `HELLO`
    NoSession = 9,
}

impl ErrorCode {
    pub const ALL: [ErrorCode; 9] = [
        ErrorCode::Crc,
        ErrorCode::Syntax,
        ErrorCode::Unknown,
        ErrorCode::Range,
        ErrorCode::Busy,
        ErrorCode::Estop,
        ErrorCode::Fault,
        ErrorCode::TooLong,
        ErrorCode::NoSession,
    ];

    /// The number on the wire.
    pub fn code(self) -> u8 {
        self as u8
    }

    /// The NAME on the wire.
    pub fn name(self) -> &'static str {
        match self {
            ErrorCode::Crc => "CRC",
            ErrorCode::Syntax => "SYNTAX",
            ErrorCode::Unknown => "UNKNOWN",
            ErrorCode::Range => "RANGE",
            ErrorCode::Busy => "BUSY",
            ErrorCode::Estop => "ESTOP",
            ErrorCode::Fault => "FAULT",
            ErrorCode::TooLong => "TOOLONG",
            ErrorCode::NoSession => "NOSESSION",
        }
    }

    pub fn from_code(code: u8) -> Option<ErrorCode> {
        ErrorCode::ALL.iter().copied().find(|c| c.code() == code)
    }

    fn from_pair(code: &[u8], name: &[u8]) -> Result<ErrorCode, ErrorCode> {
        let n = parse_u64(code)?;
        let c = u8::try_from(n)
            .ok()
            .and_then(ErrorCode::from_code)
            .ok_or(ErrorCode::Syntax)?;
        if c.name().as_bytes() == name {
            Ok(c)
        } else {
            Err(ErrorCode::Syntax)
        }
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.code(), self.name())
    }
}

/// Simulator-only verbs (`SIM ...`). The firmware answers them `ERR 3 UNKNOWN`;
/// no code path used with real hardware sends them, and a build without the
/// simulator (no `sim` feature) has none: it decodes `SIM` as the firmware
/// does, an unknown verb.
#[cfg(feature = "sim")]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SimVerb {
    /// `SIM POSE`: true joints and tip position of the twin
    Pose,
    /// `SIM COUNT`: moves executed, retransmissions, NAKs
    Count,
}

/// A request from host to device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Request {
    Hello,
    Ping,
    /// signed on-time per motor (ms): base, shoulder, elbow, wrist, gripper
    Move([i32; MOTORS]),
    Stop,
    Status,
    Led(bool),
    Reset,
    #[cfg(feature = "sim")]
    Sim(SimVerb),
}

/// The verb of a request, used as context for typed responses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Verb {
    Hello,
    Ping,
    Move,
    Stop,
    Status,
    Led,
    Reset,
    #[cfg(feature = "sim")]
    SimPose,
    #[cfg(feature = "sim")]
    SimCount,
}

impl Verb {
    /// Name as in the vectors' `rsp:<VERB>` kind (`SIM_POSE` for `SIM POSE`).
    pub fn name(self) -> &'static str {
        match self {
            Verb::Hello => "HELLO",
            Verb::Ping => "PING",
            Verb::Move => "MOVE",
            Verb::Stop => "STOP",
            Verb::Status => "STATUS",
            Verb::Led => "LED",
            Verb::Reset => "RESET",
            #[cfg(feature = "sim")]
            Verb::SimPose => "SIM_POSE",
            #[cfg(feature = "sim")]
            Verb::SimCount => "SIM_COUNT",
        }
    }

    /// Every verb of this build (the `SIM` ones only with the simulator).
    pub const ALL: &'static [Verb] = &[
        Verb::Hello,
        Verb::Ping,
        Verb::Move,
        Verb::Stop,
        Verb::Status,
        Verb::Led,
        Verb::Reset,
        #[cfg(feature = "sim")]
        Verb::SimPose,
        #[cfg(feature = "sim")]
        Verb::SimCount,
    ];

    pub fn from_name(s: &str) -> Option<Verb> {
        Verb::ALL.iter().copied().find(|v| v.name() == s)
    }
}

impl Request {
    pub fn verb(&self) -> Verb {
        match self {
            Request::Hello => Verb::Hello,
            Request::Ping => Verb::Ping,
            Request::Move(_) => Verb::Move,
            Request::Stop => Verb::Stop,
            Request::Status => Verb::Status,
            Request::Led(_) => Verb::Led,
            Request::Reset => Verb::Reset,
            #[cfg(feature = "sim")]
            Request::Sim(SimVerb::Pose) => Verb::SimPose,
            #[cfg(feature = "sim")]
            Request::Sim(SimVerb::Count) => Verb::SimCount,
        }
    }

    /// The request's text after `@<seq> ` (its canonical form), e.g. `MOVE 1 0 0 0 -5`.
    pub fn body_text(&self) -> String {
        match self {
            Request::Hello => "HELLO".into(),
            Request::Ping => "PING".into(),
            Request::Move(m) => format!("MOVE {} {} {} {} {}", m[0], m[1], m[2], m[3], m[4]),
            Request::Stop => "STOP".into(),
            Request::Status => "STATUS".into(),
            Request::Led(on) => format!("LED {}", u8::from(*on)),
            Request::Reset => "RESET".into(),
            #[cfg(feature = "sim")]
            Request::Sim(SimVerb::Pose) => "SIM POSE".into(),
            #[cfg(feature = "sim")]
            Request::Sim(SimVerb::Count) => "SIM COUNT".into(),
        }
    }
}

/// Why a move ended (`DONE ... <why>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DoneReason {
    Ok,
    Stopped,
    Watchdog,
    Estop,
}

impl DoneReason {
    pub fn name(self) -> &'static str {
        match self {
            DoneReason::Ok => "OK",
            DoneReason::Stopped => "STOPPED",
            DoneReason::Watchdog => "WATCHDOG",
            DoneReason::Estop => "ESTOP",
        }
    }
    fn from_name(s: &[u8]) -> Option<DoneReason> {
        [
            DoneReason::Ok,
            DoneReason::Stopped,
            DoneReason::Watchdog,
            DoneReason::Estop,
        ]
        .into_iter()
        .find(|r| r.name().as_bytes() == s)
    }
}

/// The device's state in `STATUS`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DeviceState {
    Idle,
    Moving,
    Estop,
    Fault,
}

impl DeviceState {
    pub fn name(self) -> &'static str {
        match self {
            DeviceState::Idle => "IDLE",
            DeviceState::Moving => "MOVING",
            DeviceState::Estop => "ESTOP",
            DeviceState::Fault => "FAULT",
        }
    }
    fn from_name(s: &[u8]) -> Option<DeviceState> {
        [
            DeviceState::Idle,
            DeviceState::Moving,
            DeviceState::Estop,
            DeviceState::Fault,
        ]
        .into_iter()
        .find(|r| r.name().as_bytes() == s)
    }
}

/// An unsolicited line from the device.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Event {
    /// power-up or reset; motors off
    Boot { protocol: u32, fw_version: String },
    /// the move started by request `seq` ended; `actual_ms` = signed ms each motor ran
    Done {
        seq: u8,
        actual_ms: [i32; MOTORS],
        why: DoneReason,
    },
    /// a line was rejected before its seq could be trusted
    Nak(ErrorCode),
    /// emergency stop taken
    Estop,
    /// a fault latched, e.g. `WATCHDOG`
    Fault(String),
}

impl Event {
    /// The event's text after `! ` (its canonical form).
    pub fn body_text(&self) -> String {
        match self {
            Event::Boot {
                protocol,
                fw_version,
            } => format!("BOOT {MAGIC} {protocol} {fw_version}"),
            Event::Done {
                seq,
                actual_ms: a,
                why,
            } => format!(
                "DONE {seq} {} {} {} {} {} {}",
                a[0],
                a[1],
                a[2],
                a[3],
                a[4],
                why.name()
            ),
            Event::Nak(c) => format!("NAK {c}"),
            Event::Estop => "ESTOP".into(),
            Event::Fault(name) => format!("FAULT {name}"),
        }
    }
}

/// A response line `@<seq> OK ...` or `@<seq> ERR <code> <NAME>`.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Reply {
    Ok { seq: u8, fields: Vec<String> },
    Err { seq: u8, code: ErrorCode },
}

impl Reply {
    pub fn seq(&self) -> u8 {
        match self {
            Reply::Ok { seq, .. } | Reply::Err { seq, .. } => *seq,
        }
    }
}

/// Any line the host receives.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum DeviceLine {
    Reply(Reply),
    Event(Event),
}

/// `HELLO`'s response: the device's identity and limits.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct HelloInfo {
    pub protocol: u32,
    pub fw_version: String,
    pub motors: u32,
    /// longest accepted motor on-time (ms)
    pub max_ms: u32,
    /// host silence during a move that trips the watchdog (ms)
    pub watchdog_ms: u32,
}

/// `STATUS`'s response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct StatusInfo {
    pub state: DeviceState,
    /// signed ms still to run per motor
    pub remaining_ms: [i32; MOTORS],
}

/// `SIM POSE`'s response (simulator only): the twin's true state.
#[cfg(feature = "sim")]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SimPoseInfo {
    /// base, shoulder, elbow, wrist (millidegrees)
    pub joints_mdeg: [i64; 4],
    /// gripper opening (micrometres)
    pub gripper_um: i64,
    /// gripper tip, table frame (micrometres)
    pub tip_um: [i64; 3],
}

#[cfg(feature = "sim")]
impl SimPoseInfo {
    /// The true joints (rad; gripper opening cm).
    pub fn joints(&self) -> crate::arm::Joints {
        let r = |mdeg: i64| (mdeg as f64 / 1000.0).to_radians();
        crate::arm::Joints {
            base_rad: r(self.joints_mdeg[0]),
            shoulder_rad: r(self.joints_mdeg[1]),
            elbow_rad: r(self.joints_mdeg[2]),
            wrist_rad: r(self.joints_mdeg[3]),
            gripper_cm: self.gripper_um as f64 / 10_000.0,
        }
    }

    /// The true gripper tip, table frame (cm).
    pub fn tip_cm(&self) -> [f64; 3] {
        self.tip_um.map(|u| u as f64 / 10_000.0)
    }
}

/// `SIM COUNT`'s response (simulator only).
#[cfg(feature = "sim")]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct SimCountInfo {
    /// MOVE requests executed (not counting retransmissions)
    pub moves: u64,
    /// retransmissions answered from memory
    pub retransmissions: u64,
    /// NAK events sent
    pub naks: u64,
}

/// The typed body of an `OK` response, by the verb it answers.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum OkBody {
    /// PING, MOVE, STOP, LED, RESET
    Empty,
    Hello(HelloInfo),
    Status(StatusInfo),
    #[cfg(feature = "sim")]
    SimPose(SimPoseInfo),
    #[cfg(feature = "sim")]
    SimCount(SimCountInfo),
}

impl OkBody {
    /// The fields after `OK`.
    pub fn fields(&self) -> Vec<String> {
        match self {
            OkBody::Empty => Vec::new(),
            OkBody::Hello(h) => vec![
                MAGIC.to_string(),
                h.protocol.to_string(),
                h.fw_version.clone(),
                h.motors.to_string(),
                h.max_ms.to_string(),
                h.watchdog_ms.to_string(),
            ],
            OkBody::Status(s) => std::iter::once(s.state.name().to_string())
                .chain(s.remaining_ms.iter().map(|v| v.to_string()))
                .collect(),
            #[cfg(feature = "sim")]
            OkBody::SimPose(p) => p
                .joints_mdeg
                .iter()
                .chain(std::iter::once(&p.gripper_um))
                .chain(p.tip_um.iter())
                .map(|v| v.to_string())
                .collect(),
            #[cfg(feature = "sim")]
            OkBody::SimCount(c) => vec![
                c.moves.to_string(),
                c.retransmissions.to_string(),
                c.naks.to_string(),
            ],
        }
    }

    /// Interpret the fields of an `OK` answering `verb`. Errors are
    /// `Syntax` (wrong form) or `Range` (a number out of its range).
    pub fn parse(verb: Verb, fields: &[String]) -> Result<OkBody, ErrorCode> {
        let f: Vec<&[u8]> = fields.iter().map(|s| s.as_bytes()).collect();
        match verb {
            Verb::Ping | Verb::Move | Verb::Stop | Verb::Led | Verb::Reset => {
                if f.is_empty() {
                    Ok(OkBody::Empty)
                } else {
                    Err(ErrorCode::Syntax)
                }
            }
            Verb::Hello => {
                if f.len() != 6 || f[0] != MAGIC.as_bytes() {
                    return Err(ErrorCode::Syntax);
                }
                let protocol = u32_field(f[1], 0, u32::MAX)?;
                if !is_token(f[2]) {
                    return Err(ErrorCode::Syntax);
                }
                let motors = u32_field(f[3], 0, u32::MAX)?;
                let max_ms = u32_field(f[4], 1, 600_000)?;
                let watchdog_ms = u32_field(f[5], 1, 600_000)?;
                Ok(OkBody::Hello(HelloInfo {
                    protocol,
                    fw_version: fields[2].clone(),
                    motors,
                    max_ms,
                    watchdog_ms,
                }))
            }
            Verb::Status => {
                if f.len() != 1 + MOTORS {
                    return Err(ErrorCode::Syntax);
                }
                let state = DeviceState::from_name(f[0]).ok_or(ErrorCode::Syntax)?;
                Ok(OkBody::Status(StatusInfo {
                    state,
                    remaining_ms: i32_fields(&f[1..])?,
                }))
            }
            #[cfg(feature = "sim")]
            Verb::SimPose => {
                if f.len() != 8 {
                    return Err(ErrorCode::Syntax);
                }
                let mut v = [0i64; 8];
                for (slot, tok) in v.iter_mut().zip(&f) {
                    *slot = parse_i64(tok)?;
                }
                Ok(OkBody::SimPose(SimPoseInfo {
                    joints_mdeg: [v[0], v[1], v[2], v[3]],
                    gripper_um: v[4],
                    tip_um: [v[5], v[6], v[7]],
                }))
            }
            #[cfg(feature = "sim")]
            Verb::SimCount => {
                if f.len() != 3 {
                    return Err(ErrorCode::Syntax);
                }
                let n = |t: &[u8]| -> Result<u64, ErrorCode> {
                    let v = parse_i64(t)?;
                    u64::try_from(v).map_err(|_| ErrorCode::Range)
                };
                Ok(OkBody::SimCount(SimCountInfo {
                    moves: n(f[0])?,
                    retransmissions: n(f[1])?,
                    naks: n(f[2])?,
                }))
            }
        }
    }
}

/// Why a request line was refused, as the device answers it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, thiserror::Error)]
pub enum RequestError {
    /// rejected before the seq could be trusted: answer `! NAK <code> <NAME>`
    #[error("line rejected before its seq was trusted: NAK {0}")]
    Nak(ErrorCode),
    /// refused with a trusted seq: answer `@<seq> ERR <code> <NAME>`
    #[error("request @{seq} refused: ERR {code}")]
    Err { seq: u8, code: ErrorCode },
}

/// A device line the host cannot use, with the error code that says why.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, thiserror::Error)]
#[error("unusable device line: {code}")]
pub struct LineError {
    pub code: ErrorCode,
}

// ---------------------------------------------------------------- framing

/// What a [`LineReader`] produces.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RxItem {
    /// a complete line body: `\r` removed, without its `\n`, not empty
    Line(Vec<u8>),
    /// a line longer than [`MAX_LINE_BYTES`] ended (it was discarded)
    TooLong,
    /// the e-stop byte was seen (the partial line was discarded)
    Estop,
}

/// Splits a byte stream into lines: drops `\r`, ignores empty lines, discards
/// overlong lines up to their `\n`, and (device side) acts on the e-stop byte.
#[derive(Debug, Clone)]
pub struct LineReader {
    buf: Vec<u8>,
    overflow: bool,
    estop_byte: bool,
}

impl LineReader {
    /// The device's reader: 0x18 is the e-stop.
    pub fn device() -> Self {
        LineReader {
            buf: Vec::with_capacity(MAX_LINE_BYTES),
            overflow: false,
            estop_byte: true,
        }
    }

    /// The host's reader: 0x18 is an ordinary (invalid) byte.
    pub fn host() -> Self {
        LineReader {
            estop_byte: false,
            ..LineReader::device()
        }
    }

    /// Feed one byte.
    pub fn push(&mut self, b: u8) -> Option<RxItem> {
        if self.estop_byte && b == ESTOP_BYTE {
            self.buf.clear();
            self.overflow = false;
            return Some(RxItem::Estop);
        }
        match b {
            b'\r' => None,
            b'\n' => {
                if self.overflow {
                    self.overflow = false;
                    self.buf.clear();
                    Some(RxItem::TooLong)
                } else if self.buf.is_empty() {
                    None
                } else {
                    Some(RxItem::Line(std::mem::take(&mut self.buf)))
                }
            }
            _ if self.overflow => None,
            _ if self.buf.len() >= MAX_BODY_BYTES => {
                self.overflow = true;
                self.buf.clear();
                None
            }
            _ => {
                self.buf.push(b);
                None
            }
        }
    }

    /// Feed many bytes, collecting what they complete.
    pub fn push_all(&mut self, bytes: &[u8]) -> Vec<RxItem> {
        bytes.iter().filter_map(|&b| self.push(b)).collect()
    }

    /// Bytes of an unfinished line held now.
    pub fn pending(&self) -> usize {
        self.buf.len()
    }
}

// --------------------------------------------------------------- decoding

/// Split `body*CRC` and check the CRC; returns the part before the `*`.
fn check_crc(line: &[u8]) -> Result<&[u8], ErrorCode> {
    let star = line.iter().position(|&b| b == b'*').ok_or(ErrorCode::Crc)?;
    let (body, rest) = line.split_at(star);
    let hex = &rest[1..];
    if hex.len() != 4 {
        return Err(ErrorCode::Crc);
    }
    let mut v: u16 = 0;
    for &h in hex {
        let d = match h {
            b'0'..=b'9' => h - b'0',
            b'A'..=b'F' => h - b'A' + 10,
            _ => return Err(ErrorCode::Crc),
        };
        v = (v << 4) | u16::from(d);
    }
    if v == crc16(body) {
        Ok(body)
    } else {
        Err(ErrorCode::Crc)
    }
}

/// A token is non-empty printable ASCII without spaces.
fn is_token(t: &[u8]) -> bool {
    !t.is_empty() && t.iter().all(|&b| (0x21..=0x7E).contains(&b))
}

/// Split on single spaces; every field must be a token.
fn fields(s: &[u8]) -> Result<Vec<&[u8]>, ErrorCode> {
    if s.is_empty() {
        return Ok(Vec::new());
    }
    let v: Vec<&[u8]> = s.split(|&b| b == b' ').collect();
    if v.iter().all(|t| is_token(t)) {
        Ok(v)
    } else {
        Err(ErrorCode::Syntax)
    }
}

/// A decimal number: `0` or optional `-` and digits without a leading zero.
/// Syntax errors are `Syntax`; a value beyond i64 saturates (it is out of any
/// range the protocol has, so callers report `Range`).
fn parse_i64(t: &[u8]) -> Result<i64, ErrorCode> {
    let (neg, digits) = match t.split_first() {
        Some((b'-', d)) => (true, d),
        _ => (false, t),
    };
    if digits.is_empty() || !digits.iter().all(u8::is_ascii_digit) {
        return Err(ErrorCode::Syntax);
    }
    if digits[0] == b'0' && (digits.len() > 1 || neg) {
        return Err(ErrorCode::Syntax);
    }
    let mut v: i64 = 0;
    for &d in digits {
        v = v.saturating_mul(10).saturating_add(i64::from(d - b'0'));
    }
    Ok(if neg { -v } else { v })
}

fn parse_u64(t: &[u8]) -> Result<u64, ErrorCode> {
    let v = parse_i64(t)?;
    if t.first() == Some(&b'-') {
        return Err(ErrorCode::Syntax);
    }
    u64::try_from(v).map_err(|_| ErrorCode::Range)
}

fn u32_field(t: &[u8], min: u32, max: u32) -> Result<u32, ErrorCode> {
    let v = parse_i64(t)?;
    if v < i64::from(min) || v > i64::from(max) {
        return Err(ErrorCode::Range);
    }
    u32::try_from(v).map_err(|_| ErrorCode::Range)
}

/// A seq: unsigned, no sign, 0..=255.
fn parse_seq(t: &[u8]) -> Result<u8, ErrorCode> {
    if t.first() == Some(&b'-') {
        return Err(ErrorCode::Syntax);
    }
    let v = parse_u64(t)?;
    u8::try_from(v).map_err(|_| ErrorCode::Range)
}

fn i32_fields(f: &[&[u8]]) -> Result<[i32; MOTORS], ErrorCode> {
    if f.len() != MOTORS {
        return Err(ErrorCode::Syntax);
    }
    let mut wide = [0i64; MOTORS];
    for (w, t) in wide.iter_mut().zip(f) {
        *w = parse_i64(t)?;
    }
    let mut out = [0i32; MOTORS];
    for (o, w) in out.iter_mut().zip(wide) {
        *o = i32::try_from(w).map_err(|_| ErrorCode::Range)?;
    }
    Ok(out)
}

/// Split `@<seq> rest` (after the CRC check); the seq's errors are NAKs.
fn split_seq(body: &[u8]) -> Result<(u8, &[u8]), ErrorCode> {
    let rest = body.strip_prefix(b"@").ok_or(ErrorCode::Syntax)?;
    let (tok, after) = match rest.iter().position(|&b| b == b' ') {
        Some(i) => (&rest[..i], &rest[i + 1..]),
        None => (rest, &rest[rest.len()..]),
    };
    Ok((parse_seq(tok)?, after))
}

/// A request's verb and the bytes of its arguments (`None`: none given).
type VerbArgs<'a> = (Verb, Option<&'a [u8]>);

/// The verb of `SIM <sub> [args]`, the simulator's requests, and the
/// arguments after it; `None` when `verb` is not `SIM`.
#[cfg(feature = "sim")]
fn sim_verb<'a>(verb: &[u8], args: Option<&'a [u8]>) -> Option<Result<VerbArgs<'a>, ErrorCode>> {
    if verb != b"SIM" {
        return None;
    }
    let mut p = args.unwrap_or(&[]).splitn(2, |&b| b == b' ');
    let kind = match p.next().unwrap_or(&[]) {
        b"POSE" => Verb::SimPose,
        b"COUNT" => Verb::SimCount,
        _ => return Some(Err(ErrorCode::Unknown)),
    };
    Some(Ok((kind, p.next())))
}

/// Without the simulator there are no `SIM` requests: `SIM` is an unknown
/// verb, as on the firmware.
#[cfg(not(feature = "sim"))]
fn sim_verb<'a>(_verb: &[u8], _args: Option<&'a [u8]>) -> Option<Result<VerbArgs<'a>, ErrorCode>> {
    None
}

/// Decode one request line body (as produced by [`LineReader`]: `\r`
/// removed, no `\n`). `max_ms` is the device's longest on-time for `MOVE`.
pub fn decode_request(line: &[u8], max_ms: u32) -> Result<(u8, Request), RequestError> {
    if line.len() > MAX_BODY_BYTES {
        return Err(RequestError::Nak(ErrorCode::TooLong));
    }
    let body = check_crc(line).map_err(RequestError::Nak)?;
    let (seq, rest) = split_seq(body).map_err(RequestError::Nak)?;
    let err = |code| RequestError::Err { seq, code };
    // The verb is the first space-separated piece (maybe empty: syntax).
    let mut parts = rest.splitn(2, |&b| b == b' ');
    let verb = parts.next().unwrap_or(&[]);
    let args_raw = parts.next();
    if verb.is_empty() {
        return Err(err(ErrorCode::Syntax));
    }
    let (verb_kind, args_raw) = match sim_verb(verb, args_raw) {
        Some(r) => r.map_err(err)?,
        None => {
            let kind = match verb {
                b"HELLO" => Verb::Hello,
                b"PING" => Verb::Ping,
                b"MOVE" => Verb::Move,
                b"STOP" => Verb::Stop,
                b"STATUS" => Verb::Status,
                b"LED" => Verb::Led,
                b"RESET" => Verb::Reset,
                _ => return Err(err(ErrorCode::Unknown)),
            };
            (kind, args_raw)
        }
    };
    // `Some(b"")` means a trailing space: a syntax error.
    let args = match args_raw {
        None => Vec::new(),
        Some([]) => return Err(err(ErrorCode::Syntax)),
        Some(a) => fields(a).map_err(err)?,
    };
    let no_args = |r: Request| {
        if args.is_empty() {
            Ok((seq, r))
        } else {
            Err(err(ErrorCode::Syntax))
        }
    };
    match verb_kind {
        Verb::Hello => no_args(Request::Hello),
        Verb::Ping => no_args(Request::Ping),
        Verb::Stop => no_args(Request::Stop),
        Verb::Status => no_args(Request::Status),
        Verb::Reset => no_args(Request::Reset),
        #[cfg(feature = "sim")]
        Verb::SimPose => no_args(Request::Sim(SimVerb::Pose)),
        #[cfg(feature = "sim")]
        Verb::SimCount => no_args(Request::Sim(SimVerb::Count)),
        Verb::Led => {
            if args.len() != 1 {
                return Err(err(ErrorCode::Syntax));
            }
            match parse_i64(args[0]).map_err(err)? {
                0 => Ok((seq, Request::Led(false))),
                1 => Ok((seq, Request::Led(true))),
                _ => Err(err(ErrorCode::Range)),
            }
        }
        Verb::Move => {
            if args.len() != MOTORS {
                return Err(err(ErrorCode::Syntax));
            }
            let mut wide = [0i64; MOTORS];
            for (w, t) in wide.iter_mut().zip(&args) {
                *w = parse_i64(t).map_err(err)?;
            }
            let mut m = [0i32; MOTORS];
            for (o, w) in m.iter_mut().zip(wide) {
                if w.unsigned_abs() > u64::from(max_ms) {
                    return Err(err(ErrorCode::Range));
                }
                *o = i32::try_from(w).map_err(|_| err(ErrorCode::Range))?;
            }
            Ok((seq, Request::Move(m)))
        }
    }
}

/// Decode one line the host received, without knowing what it asked.
pub fn decode_device_line(line: &[u8]) -> Result<DeviceLine, LineError> {
    let e = |code| LineError { code };
    if line.len() > MAX_BODY_BYTES {
        return Err(e(ErrorCode::TooLong));
    }
    let body = check_crc(line).map_err(e)?;
    if let Some(rest) = body.strip_prefix(b"! ") {
        return decode_event(rest).map(DeviceLine::Event).map_err(e);
    }
    if body.first() != Some(&b'@') {
        return Err(e(ErrorCode::Syntax));
    }
    let (seq, rest) = split_seq(body).map_err(e)?;
    let f = fields(rest).map_err(e)?;
    match f.split_first() {
        Some((&b"OK", tail)) => Ok(DeviceLine::Reply(Reply::Ok {
            seq,
            fields: tail
                .iter()
                .map(|t| String::from_utf8_lossy(t).into_owned())
                .collect(),
        })),
        Some((&b"ERR", [code, name])) => Ok(DeviceLine::Reply(Reply::Err {
            seq,
            code: ErrorCode::from_pair(code, name).map_err(e)?,
        })),
        _ => Err(e(ErrorCode::Syntax)),
    }
}

fn decode_event(rest: &[u8]) -> Result<Event, ErrorCode> {
    let f = fields(rest)?;
    let (name, args) = f.split_first().ok_or(ErrorCode::Syntax)?;
    match *name {
        b"BOOT" => match args {
            [magic, proto, fw] if *magic == MAGIC.as_bytes() => Ok(Event::Boot {
                protocol: u32_field(proto, 0, u32::MAX)?,
                fw_version: String::from_utf8_lossy(fw).into_owned(),
            }),
            _ => Err(ErrorCode::Syntax),
        },
        b"DONE" => {
            if args.len() != 2 + MOTORS {
                return Err(ErrorCode::Syntax);
            }
            let why = DoneReason::from_name(args[1 + MOTORS]).ok_or(ErrorCode::Syntax)?;
            let actual_ms = i32_fields(&args[1..1 + MOTORS])?;
            let seq = parse_seq(args[0])?;
            Ok(Event::Done {
                seq,
                actual_ms,
                why,
            })
        }
        b"NAK" => match args {
            [code, name] => Ok(Event::Nak(ErrorCode::from_pair(code, name)?)),
            _ => Err(ErrorCode::Syntax),
        },
        b"ESTOP" => {
            if args.is_empty() {
                Ok(Event::Estop)
            } else {
                Err(ErrorCode::Syntax)
            }
        }
        b"FAULT" => match args {
            [n] if is_fault_name(n) => Ok(Event::Fault(String::from_utf8_lossy(n).into_owned())),
            _ => Err(ErrorCode::Syntax),
        },
        _ => Err(ErrorCode::Unknown),
    }
}

/// Fault names are upper-case words: a letter, then letters, digits or `_`.
fn is_fault_name(n: &[u8]) -> bool {
    n.first().is_some_and(u8::is_ascii_uppercase)
        && n.iter()
            .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || *b == b'_')
}

/// Decode a line the host received while waiting for the answer to `verb`:
/// an `OK` is checked against that verb's response form.
pub fn decode_response(line: &[u8], verb: Verb) -> Result<TypedLine, LineError> {
    match decode_device_line(line)? {
        DeviceLine::Reply(Reply::Ok { seq, fields }) => OkBody::parse(verb, &fields)
            .map(|body| TypedLine::Ok { seq, body })
            .map_err(|code| LineError { code }),
        DeviceLine::Reply(Reply::Err { seq, code }) => Ok(TypedLine::Err { seq, code }),
        DeviceLine::Event(ev) => Ok(TypedLine::Event(ev)),
    }
}

/// A device line read in the context of a known request verb.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum TypedLine {
    Ok { seq: u8, body: OkBody },
    Err { seq: u8, code: ErrorCode },
    Event(Event),
}

// --------------------------------------------------------------- encoding

/// Frame a body: append `*CRC\n`.
pub fn frame(body: &str) -> Vec<u8> {
    let mut v = Vec::with_capacity(body.len() + 6);
    v.extend_from_slice(body.as_bytes());
    v.extend_from_slice(format!("*{:04X}\n", crc16(body.as_bytes())).as_bytes());
    v
}

/// `@<seq> <VERB> ...*CRC\n`
pub fn encode_request(seq: u8, req: &Request) -> Vec<u8> {
    frame(&format!("@{seq} {}", req.body_text()))
}

/// `@<seq> OK[ fields]*CRC\n`
pub fn encode_ok(seq: u8, fields: &[String]) -> Vec<u8> {
    let mut s = format!("@{seq} OK");
    for f in fields {
        s.push(' ');
        s.push_str(f);
    }
    frame(&s)
}

/// `@<seq> ERR <code> <NAME>*CRC\n`
pub fn encode_err(seq: u8, code: ErrorCode) -> Vec<u8> {
    frame(&format!("@{seq} ERR {code}"))
}

/// `@<seq> OK ...` or `@<seq> ERR ...`.
pub fn encode_reply(reply: &Reply) -> Vec<u8> {
    match reply {
        Reply::Ok { seq, fields } => encode_ok(*seq, fields),
        Reply::Err { seq, code } => encode_err(*seq, *code),
    }
}

/// `! <EVENT> ...*CRC\n`
pub fn encode_event(ev: &Event) -> Vec<u8> {
    frame(&format!("! {}", ev.body_text()))
}

/// Show bytes as the vectors write them (`\n`, `\r`, `\t`, `\\`, `\xHH`).
pub fn escape(bytes: &[u8]) -> String {
    let mut s = String::new();
    for &b in bytes {
        match b {
            b'\n' => s.push_str("\\n"),
            b'\r' => s.push_str("\\r"),
            b'\t' => s.push_str("\\t"),
            b'\\' => s.push_str("\\\\"),
            0x20..=0x7E => s.push(b as char),
            _ => s.push_str(&format!("\\x{b:02X}")),
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_check_value_and_protocol_examples() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
        assert_eq!(encode_request(1, &Request::Hello), b"@1 HELLO*4BD0\n");
        assert_eq!(encode_request(2, &Request::Ping), b"@2 PING*60BD\n");
        assert_eq!(
            encode_request(17, &Request::Move([1200, -800, 0, 300, 0])),
            b"@17 MOVE 1200 -800 0 300 0*45B9\n"
        );
    }

    #[test]
    fn numbers() {
        assert_eq!(parse_i64(b"0"), Ok(0));
        assert_eq!(parse_i64(b"-12"), Ok(-12));
        assert_eq!(parse_i64(b"-0"), Err(ErrorCode::Syntax));
        assert_eq!(parse_i64(b"+1"), Err(ErrorCode::Syntax));
        assert_eq!(parse_i64(b"007"), Err(ErrorCode::Syntax));
        assert_eq!(parse_i64(b"99999999999999999999999"), Ok(i64::MAX));
        assert_eq!(parse_seq(b"255"), Ok(255));
        assert_eq!(parse_seq(b"256"), Err(ErrorCode::Range));
    }

    #[test]
    fn reader_drops_cr_and_handles_overlong_and_estop() {
        let mut r = LineReader::device();
        assert_eq!(
            r.push_all(b"@2 P\rING*60BD\n"),
            vec![RxItem::Line(b"@2 PING*60BD".to_vec())]
        );
        let long = vec![b'A'; 200];
        let mut items = r.push_all(&long);
        items.extend(r.push_all(b"\n@2 PING*60BD\n"));
        assert_eq!(
            items,
            vec![RxItem::TooLong, RxItem::Line(b"@2 PING*60BD".to_vec())]
        );
        assert_eq!(r.push_all(b"@2 PI\x18"), vec![RxItem::Estop]);
        assert_eq!(r.pending(), 0);
        let mut h = LineReader::host();
        assert_eq!(h.push_all(b"\x18\n"), vec![RxItem::Line(vec![0x18])]);
    }

    #[test]
    fn exactly_95_bytes_is_a_line_96_is_too_long() {
        let mut r = LineReader::device();
        let ok = vec![b'A'; 95];
        let mut s = ok.clone();
        s.push(b'\n');
        assert_eq!(r.push_all(&s), vec![RxItem::Line(ok)]);
        let mut s = vec![b'A'; 96];
        s.push(b'\n');
        assert_eq!(r.push_all(&s), vec![RxItem::TooLong]);
    }

    #[test]
    fn typed_round_trip_of_a_status() {
        let body = OkBody::Status(StatusInfo {
            state: DeviceState::Moving,
            remaining_ms: [5, -6, 0, 0, 1],
        });
        let line = encode_ok(9, &body.fields());
        let l = &line[..line.len() - 1];
        assert_eq!(
            decode_response(l, Verb::Status),
            Ok(TypedLine::Ok { seq: 9, body })
        );
    }
}
