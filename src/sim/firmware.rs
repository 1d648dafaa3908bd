//! The real AVR firmware in the loop: builds `firmware/` (the ELF and the
//! simavr harness `pickcell-sim`) with make, starts the harness, which puts
//! the emulated ATmega328P's UART0 on a pseudo-terminal, and reads the
//! harness's pin log (every motor pin change with its emulated time).
//!
//! The host talks to the emulated chip through the pty exactly as it would
//! to a real board on a USB serial port; the pin log is what an oscilloscope
//! on the H-bridge inputs would show. Nothing here knows the firmware's
//! internals: timing checks and the simulated arm work from the pins alone.
//!
//! Pin log format (one entry a line, written by `firmware/sim/harness.c`,
//! documented in `firmware/README.md`):
//!
//! ```text
//! PTY <path>                      the pty of UART0 (first line on stdout)
//! PIN <cycle> <ns> <name> <0|1>   name: base+ base- shoulder+ ... gripper- led
//! RX <cycle> <ns> <hex>           UART0 received 0a ('\n') or 18 (e-stop)
//! RESET <cycle> <ns>              the MCU was reset (PIN ... 0 follow for pins that were high)
//! LAG <cycle> <ns> <lag_us>       emulation fell behind wall time
//! END <cycle> <ns> <wall_ns>      the harness stopped (wall time over the same span)
//! ```
//!
//! Times are emulated nanoseconds since power-up (cycle * 1e9 / 16 MHz).

use std::io::{BufRead, BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;

use thiserror::Error;

use crate::sim::arm::SimCell;

/// Motor names in protocol order (MOVE m0..m4), as the pin log spells them.
pub const MOTOR_NAMES: [&str; 5] = ["base", "shoulder", "elbow", "wrist", "gripper"];

/// What went wrong building, starting or reading the firmware emulation.
#[derive(Debug, Error)]
pub enum FirmwareError {
    #[error(
        "cannot run `make -C {dir}`: {source} (the firmware needs make, gcc-avr, avr-libc, simavr, libsimavr-dev and libelf-dev; run scripts/setup.sh)"
    )]
    MakeSpawn {
        dir: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "`make -C {dir} {target}` failed (exit {status}); is the AVR toolchain and simavr installed (scripts/setup.sh)? last output:\n{output}"
    )]
    MakeFailed {
        dir: PathBuf,
        target: String,
        status: i32,
        output: String,
    },
    #[error("cannot start the firmware harness {harness}: {source}")]
    Spawn {
        harness: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "the firmware harness {harness} did not report its pty within {waited_ms} ms: {detail}"
    )]
    NoPty {
        harness: PathBuf,
        waited_ms: u64,
        detail: String,
    },
    #[error("cannot read the pin log {path}: {source}")]
    ReadLog {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("pin log {path}, line {line}: cannot parse {text:?}")]
    BadLogLine {
        path: PathBuf,
        line: usize,
        text: String,
    },
}

/// The two files `make -C firmware all sim` produces.
#[derive(Debug, Clone)]
pub struct FirmwareBuild {
    /// The firmware, `firmware/build/pickcell.elf`.
    pub elf: PathBuf,
    /// The simavr harness, `firmware/build/pickcell-sim`.
    pub harness: PathBuf,
    /// The `avr-size` summary line printed by the build (flash and RAM use).
    pub size_report: Option<String>,
}

/// Build the firmware and the harness with make in `firmware_dir`.
pub fn build(firmware_dir: &Path) -> Result<FirmwareBuild, FirmwareError> {
    let target = "all sim";
    let out = Command::new("make")
        .arg("-s")
        .arg("-C")
        .arg(firmware_dir)
        .args(["all", "sim"])
        .output()
        .map_err(|source| FirmwareError::MakeSpawn {
            dir: firmware_dir.to_path_buf(),
            source,
        })?;
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    if !out.status.success() {
        let mut output = stdout.clone();
        output.push_str(&String::from_utf8_lossy(&out.stderr));
        let tail: Vec<&str> = output.lines().rev().take(15).collect();
        return Err(FirmwareError::MakeFailed {
            dir: firmware_dir.to_path_buf(),
            target: target.into(),
            status: out.status.code().unwrap_or(-1),
            output: tail.into_iter().rev().collect::<Vec<_>>().join("\n"),
        });
    }
    let size_report = stdout
        .lines()
        .find(|l| l.starts_with("pickcell.elf: flash"))
        .map(str::to_string);
    let build = firmware_dir.join("build");
    Ok(FirmwareBuild {
        elf: build.join("pickcell.elf"),
        harness: build.join("pickcell-sim"),
        size_report,
    })
}

/// A running `pickcell-sim`: the emulated board with UART0 on a pty.
/// Dropping it ends the harness (SIGTERM, then SIGKILL) and waits for it;
/// the harness also ends when the thread that started it exits.
#[derive(Debug)]
pub struct FirmwareSim {
    child: Child,
    pty: PathBuf,
    log_path: PathBuf,
}

impl FirmwareSim {
    /// Start the harness on `build.elf`, logging pin changes to `log_path`,
    /// and (with `link`) making a symlink to the pty there. Waits up to
    /// `timeout` for the harness to report its pty.
    pub fn start(
        build: &FirmwareBuild,
        log_path: &Path,
        link: Option<&Path>,
        timeout: Duration,
    ) -> Result<FirmwareSim, FirmwareError> {
        let mut cmd = Command::new(&build.harness);
        cmd.arg("--log").arg(log_path);
        if let Some(l) = link {
            cmd.arg("--link").arg(l);
        }
        cmd.arg(&build.elf)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        // The harness belongs to this process: its own process group, so a
        // Ctrl-C at the terminal reaches only us (we end it, and it removes
        // its link), and SIGTERM when the thread that started it dies.
        {
            use std::os::unix::process::CommandExt;
            cmd.process_group(0);
            // SAFETY: prctl(PR_SET_PDEATHSIG) is async-signal-safe and only
            // sets an attribute of the child between fork and exec.
            unsafe {
                cmd.pre_exec(|| {
                    if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    Ok(())
                });
            }
        }
        let mut child = cmd.spawn().map_err(|source| FirmwareError::Spawn {
            harness: build.harness.clone(),
            source,
        })?;
        let (tx, rx) = mpsc::channel();
        if let Some(stdout) = child.stdout.take() {
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stdout);
                let mut line = String::new();
                loop {
                    line.clear();
                    match reader.read_line(&mut line) {
                        Ok(0) | Err(_) => break,
                        Ok(_) => {
                            if let Some(p) = line.trim_end().strip_prefix("PTY ") {
                                let _ = tx.send(PathBuf::from(p));
                            }
                        }
                    }
                }
            });
        }
        let mut stderr_text = String::new();
        let pty = match rx.recv_timeout(timeout) {
            Ok(p) => p,
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                if let Some(mut e) = child.stderr.take() {
                    let _ = e.read_to_string(&mut stderr_text);
                }
                return Err(FirmwareError::NoPty {
                    harness: build.harness.clone(),
                    waited_ms: timeout.as_millis() as u64,
                    detail: stderr_text.trim().to_string(),
                });
            }
        };
        // Drain stderr (simavr's chatter) so the harness never blocks on it.
        if let Some(mut e) = child.stderr.take() {
            std::thread::spawn(move || {
                let mut sink = Vec::new();
                let _ = e.read_to_end(&mut sink);
            });
        }
        tracing::debug!(pty = %pty.display(), log = %log_path.display(), "firmware harness started");
        Ok(FirmwareSim {
            child,
            pty,
            log_path: log_path.to_path_buf(),
        })
    }

    /// The pty the emulated UART0 is connected to.
    pub fn pty(&self) -> &Path {
        &self.pty
    }

    /// Where the harness writes its pin log.
    pub fn log_path(&self) -> &Path {
        &self.log_path
    }

    /// Read and parse the pin log as written so far.
    pub fn read_log(&self) -> Result<PinLog, FirmwareError> {
        PinLog::read(&self.log_path)
    }

    /// Whether the harness process is still running.
    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for FirmwareSim {
    /// SIGTERM (the harness removes its `--link` and flushes its log), then
    /// SIGKILL if it has not ended within half a second.
    fn drop(&mut self) {
        if let Ok(pid) = libc::pid_t::try_from(self.child.id()) {
            // SAFETY: kill(2) on our own child, by its pid.
            unsafe {
                libc::kill(pid, libc::SIGTERM);
            }
            for _ in 0..50 {
                if !matches!(self.child.try_wait(), Ok(None)) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One pin of the board that the log names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pin {
    /// A motor's direction input: `motor` 0..5 in protocol order, `dir` +1
    /// (the protocol's + direction) or -1.
    Motor { motor: usize, dir: i8 },
    /// The arm's LED.
    Led,
}

impl Pin {
    /// Parse a pin-log name (`base+`, `gripper-`, `led`).
    pub fn from_name(name: &str) -> Option<Pin> {
        if name == "led" {
            return Some(Pin::Led);
        }
        let (motor_name, dir) = if let Some(m) = name.strip_suffix('+') {
            (m, 1)
        } else if let Some(m) = name.strip_suffix('-') {
            (m, -1)
        } else {
            return None;
        };
        let motor = MOTOR_NAMES.iter().position(|n| *n == motor_name)?;
        Some(Pin::Motor { motor, dir })
    }
}

/// One entry of the pin log; `t_ns` is emulated time since power-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogEntry {
    /// A pin changed to `high`.
    Pin {
        cycle: u64,
        t_ns: u64,
        pin: Pin,
        high: bool,
    },
    /// UART0 received `byte` (only '\n' and 0x18 are logged).
    Rx { cycle: u64, t_ns: u64, byte: u8 },
    /// The MCU was reset.
    Reset { cycle: u64, t_ns: u64 },
    /// Emulation fell behind wall time by `lag_us`.
    Lag { cycle: u64, t_ns: u64, lag_us: u64 },
    /// The harness stopped; `wall_ns` is the wall time over the span `t_ns`
    /// is the emulated time of.
    End { cycle: u64, t_ns: u64, wall_ns: u64 },
}

impl LogEntry {
    /// Emulated time of the entry, ns.
    pub fn t_ns(&self) -> u64 {
        match *self {
            LogEntry::Pin { t_ns, .. }
            | LogEntry::Rx { t_ns, .. }
            | LogEntry::Reset { t_ns, .. }
            | LogEntry::Lag { t_ns, .. }
            | LogEntry::End { t_ns, .. } => t_ns,
        }
    }
}

/// One interval during which a motor pin was high.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MotorRun {
    /// Motor 0..5 in protocol order.
    pub motor: usize,
    /// +1 or -1: which of its two pins was high.
    pub dir: i8,
    /// Emulated time the pin went high, ns.
    pub on_ns: u64,
    /// Emulated time it went low, ns; `None` while still high at the log's end.
    pub off_ns: Option<u64>,
}

impl MotorRun {
    /// Length of the run in ms (None while still running).
    pub fn duration_ms(&self) -> Option<f64> {
        self.off_ns
            .map(|off| off.saturating_sub(self.on_ns) as f64 / 1e6)
    }
}

/// The parsed pin log.
#[derive(Debug, Clone, Default)]
pub struct PinLog {
    pub entries: Vec<LogEntry>,
}

fn parse_u64(s: Option<&str>) -> Option<u64> {
    s?.parse().ok()
}

impl PinLog {
    /// Read and parse a pin-log file. A last line without its '\n' (still
    /// being written) is ignored.
    pub fn read(path: &Path) -> Result<PinLog, FirmwareError> {
        let text = std::fs::read_to_string(path).map_err(|source| FirmwareError::ReadLog {
            path: path.to_path_buf(),
            source,
        })?;
        let complete = match text.rfind('\n') {
            Some(i) => &text[..=i],
            None => "",
        };
        PinLog::parse(complete).map_err(|(line, text)| FirmwareError::BadLogLine {
            path: path.to_path_buf(),
            line,
            text,
        })
    }

    /// Parse pin-log text; on error, the 1-based line number and its text.
    pub fn parse(text: &str) -> Result<PinLog, (usize, String)> {
        let mut entries = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if line.is_empty() {
                continue;
            }
            match parse_line(line) {
                Some(Some(e)) => entries.push(e),
                Some(None) => {}
                None => return Err((i + 1, line.to_string())),
            }
        }
        Ok(PinLog { entries })
    }

    /// Every interval a motor pin was high, in the order they began.
    pub fn runs(&self) -> Vec<MotorRun> {
        let mut open: Vec<MotorRun> = Vec::new();
        let mut done: Vec<MotorRun> = Vec::new();
        for e in &self.entries {
            if let LogEntry::Pin {
                t_ns,
                pin: Pin::Motor { motor, dir },
                high,
                ..
            } = *e
            {
                if high {
                    open.push(MotorRun {
                        motor,
                        dir,
                        on_ns: t_ns,
                        off_ns: None,
                    });
                } else if let Some(k) = open.iter().position(|r| r.motor == motor && r.dir == dir) {
                    let mut r = open.remove(k);
                    r.off_ns = Some(t_ns);
                    done.push(r);
                }
            }
        }
        done.extend(open);
        done.sort_by_key(|r| (r.on_ns, r.motor));
        done
    }

    /// Times (ns) at which some motor had both of its pins high, with the motor.
    pub fn both_directions_on(&self) -> Vec<(usize, u64)> {
        let mut level = [[false; 2]; 5];
        let mut bad = Vec::new();
        for e in &self.entries {
            if let LogEntry::Pin {
                t_ns,
                pin: Pin::Motor { motor, dir },
                high,
                ..
            } = *e
            {
                level[motor][if dir > 0 { 0 } else { 1 }] = high;
                if level[motor][0] && level[motor][1] {
                    bad.push((motor, t_ns));
                }
            }
        }
        bad
    }

    /// The first time at or after `t_ns` at which every motor pin is low,
    /// or None if some pin is still high at the end of the log.
    pub fn all_off_from(&self, t_ns: u64) -> Option<u64> {
        let mut high = [[false; 2]; 5];
        let any_high = |h: &[[bool; 2]; 5]| h.iter().flatten().any(|x| *x);
        let mut checked_start = false;
        for e in &self.entries {
            if let LogEntry::Pin {
                t_ns: t,
                pin: Pin::Motor { motor, dir },
                high: h,
                ..
            } = *e
            {
                if t > t_ns && !checked_start {
                    checked_start = true;
                    if !any_high(&high) {
                        return Some(t_ns);
                    }
                }
                high[motor][if dir > 0 { 0 } else { 1 }] = h;
                if t > t_ns && !any_high(&high) {
                    return Some(t);
                }
            }
        }
        if any_high(&high) { None } else { Some(t_ns) }
    }

    /// Emulated times (ns) at which UART0 received `byte` ('\n' or 0x18).
    pub fn rx_times(&self, byte: u8) -> Vec<u64> {
        self.entries
            .iter()
            .filter_map(|e| match *e {
                LogEntry::Rx { t_ns, byte: b, .. } if b == byte => Some(t_ns),
                _ => None,
            })
            .collect()
    }

    /// The emulated time of the last entry, ns.
    pub fn last_ns(&self) -> u64 {
        self.entries.last().map(LogEntry::t_ns).unwrap_or(0)
    }
}

/// A pin-log line that does not follow the format.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("malformed pin-log line {0:?}")]
pub struct MalformedLine(pub String);

impl LogEntry {
    /// Parse one pin-log line: `Ok(None)` for a line that carries no entry
    /// (`PTY ...`).
    pub fn parse_line(line: &str) -> Result<Option<LogEntry>, MalformedLine> {
        parse_line(line).ok_or_else(|| MalformedLine(line.to_string()))
    }
}

/// Some(Some(entry)), Some(None) for a line to skip (PTY), None when malformed.
fn parse_line(line: &str) -> Option<Option<LogEntry>> {
    let mut w = line.split(' ');
    let kind = w.next()?;
    if kind == "PTY" {
        return Some(None);
    }
    let cycle = parse_u64(w.next())?;
    let t_ns = parse_u64(w.next())?;
    let entry = match kind {
        "PIN" => {
            let pin = Pin::from_name(w.next()?)?;
            let high = match w.next()? {
                "0" => false,
                "1" => true,
                _ => return None,
            };
            LogEntry::Pin {
                cycle,
                t_ns,
                pin,
                high,
            }
        }
        "RX" => LogEntry::Rx {
            cycle,
            t_ns,
            byte: u8::from_str_radix(w.next()?, 16).ok()?,
        },
        "RESET" => LogEntry::Reset { cycle, t_ns },
        "LAG" => LogEntry::Lag {
            cycle,
            t_ns,
            lag_us: parse_u64(w.next())?,
        },
        "END" => LogEntry::End {
            cycle,
            t_ns,
            wall_ns: parse_u64(w.next())?,
        },
        _ => return None,
    };
    if w.next().is_some() {
        return None;
    }
    Some(Some(entry))
}

// ------------------------------------------------- the pins drive the twin

/// Turns the pin log into motion of the simulated arm: while a motor's
/// pin is high the twin's motor runs in that direction, exactly as the
/// device's own simulator drives it (`SimArm::drive` over the on-time
/// window), so the twin moves by what the firmware really did on its pins.
/// A move begins (`SimArm::begin_move`) when a pin goes high while every
/// motor pin was low. Nothing is taken from the protocol lines.
#[derive(Debug)]
pub struct PinDriver {
    cell: Arc<Mutex<SimCell>>,
    /// per motor: (direction, time it went on, ms of on-time already applied)
    on: [Option<(i8, u64, f64)>; 5],
    /// entries applied so far
    pub applied: u64,
    /// emulated time of the last entry applied, ns
    pub last_ns: u64,
}

impl PinDriver {
    pub fn new(cell: Arc<Mutex<SimCell>>) -> Self {
        PinDriver {
            cell,
            on: [None; 5],
            applied: 0,
            last_ns: 0,
        }
    }

    /// The twin being driven.
    pub fn cell(&self) -> Arc<Mutex<SimCell>> {
        self.cell.clone()
    }

    /// Apply one log entry.
    pub fn apply(&mut self, e: &LogEntry) {
        self.applied += 1;
        self.last_ns = self.last_ns.max(e.t_ns());
        let LogEntry::Pin {
            t_ns,
            pin: Pin::Motor { motor, dir },
            high,
            ..
        } = *e
        else {
            if let LogEntry::Reset { t_ns, .. } = *e {
                // A reset drives every pin low.
                for m in 0..5 {
                    self.finish(m, t_ns);
                }
            }
            return;
        };
        if high {
            let idle = self.on.iter().all(Option::is_none);
            if let (true, Ok(mut c)) = (idle, self.cell.lock()) {
                c.arm.begin_move();
            }
            self.finish(motor, t_ns);
            self.on[motor] = Some((dir, t_ns, 0.0));
        } else if matches!(self.on[motor], Some((d, _, _)) if d == dir) {
            self.finish(motor, t_ns);
        }
    }

    /// Bring every running motor's motion up to emulated time `t_ns`.
    pub fn advance_to(&mut self, t_ns: u64) {
        for m in 0..5 {
            if let Some((dir, on_ns, done_ms)) = self.on[m] {
                let to_ms = t_ns.saturating_sub(on_ns) as f64 / 1e6;
                if to_ms > done_ms {
                    self.drive(m, dir, done_ms, to_ms);
                    self.on[m] = Some((dir, on_ns, to_ms));
                }
            }
        }
    }

    fn finish(&mut self, m: usize, t_ns: u64) {
        if let Some((dir, on_ns, done_ms)) = self.on[m].take() {
            let to_ms = t_ns.saturating_sub(on_ns) as f64 / 1e6;
            self.drive(m, dir, done_ms, to_ms);
        }
    }

    fn drive(&mut self, m: usize, dir: i8, from_ms: f64, to_ms: f64) {
        if let Ok(mut c) = self.cell.lock() {
            let SimCell { arm, world } = &mut *c;
            arm.drive(world, m, dir, from_ms, to_ms);
        }
    }
}

/// A thread that follows a growing pin-log file and drives a twin with it.
pub struct PinFollower {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<PinDriver, FirmwareError>>>,
}

impl PinFollower {
    /// Follow `log_path` (polling every `poll`), driving `cell`.
    pub fn spawn(log_path: &Path, cell: Arc<Mutex<SimCell>>, poll: Duration) -> PinFollower {
        let stop = Arc::new(AtomicBool::new(false));
        let path = log_path.to_path_buf();
        let stop2 = stop.clone();
        let thread = std::thread::spawn(move || follow(&path, PinDriver::new(cell), &stop2, poll));
        PinFollower {
            stop,
            thread: Some(thread),
        }
    }

    /// Stop following (after reading what the log holds now); returns the
    /// driver, or the error that ended the thread.
    pub fn stop(mut self) -> Result<PinDriver, FirmwareError> {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            _ => Err(FirmwareError::ReadLog {
                path: PathBuf::new(),
                source: std::io::Error::other("pin follower thread panicked"),
            }),
        }
    }
}

impl Drop for PinFollower {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn follow(
    path: &Path,
    mut driver: PinDriver,
    stop: &AtomicBool,
    poll: Duration,
) -> Result<PinDriver, FirmwareError> {
    let read_err = |source| FirmwareError::ReadLog {
        path: path.to_path_buf(),
        source,
    };
    let mut offset = 0u64;
    let mut partial = String::new();
    let mut line_no = 0usize;
    loop {
        let last_round = stop.load(Ordering::SeqCst);
        match std::fs::File::open(path) {
            Ok(mut f) => {
                f.seek(SeekFrom::Start(offset)).map_err(read_err)?;
                let mut chunk = String::new();
                let n = f.read_to_string(&mut chunk).map_err(read_err)?;
                offset += n as u64;
                partial.push_str(&chunk);
                while let Some(i) = partial.find('\n') {
                    let line: String = partial.drain(..=i).collect();
                    line_no += 1;
                    let text = line.trim_end();
                    if text.is_empty() {
                        continue;
                    }
                    match LogEntry::parse_line(text) {
                        Ok(Some(e)) => driver.apply(&e),
                        Ok(None) => {}
                        Err(_) => {
                            return Err(FirmwareError::BadLogLine {
                                path: path.to_path_buf(),
                                line: line_no,
                                text: text.to_string(),
                            });
                        }
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(read_err(e)),
        }
        if last_round {
            let t = driver.last_ns;
            driver.advance_to(t);
            return Ok(driver);
        }
        std::thread::sleep(poll);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOG: &str = "PTY /dev/pts/3\n\
        RX 100 6250 0a\n\
        PIN 16000 1000000 base+ 1\n\
        PIN 16000 1000000 wrist- 1\n\
        PIN 48000 3000000 wrist- 0\n\
        PIN 64000 4000000 base+ 0\n\
        RX 80000 5000000 18\n\
        PIN 96000 6000000 gripper+ 1\n\
        PIN 96100 6006250 gripper+ 0\n\
        LAG 97000 6062500 7000\n\
        END 98000 6125000 6126000\n";

    #[test]
    fn parses_every_kind_and_pairs_runs() {
        let log = PinLog::parse(LOG).expect("parses");
        assert_eq!(log.entries.len(), 10);
        assert_eq!(
            log.entries[9],
            LogEntry::End {
                cycle: 98000,
                t_ns: 6_125_000,
                wall_ns: 6_126_000
            }
        );
        let runs = log.runs();
        assert_eq!(runs.len(), 3);
        assert_eq!(
            runs[0],
            MotorRun {
                motor: 0,
                dir: 1,
                on_ns: 1_000_000,
                off_ns: Some(4_000_000)
            }
        );
        assert_eq!(runs[1].motor, 3);
        assert_eq!(runs[1].dir, -1);
        assert_eq!(runs[1].duration_ms(), Some(2.0));
        assert_eq!(runs[2].motor, 4);
        assert_eq!(log.rx_times(0x18), vec![5_000_000]);
        assert_eq!(log.rx_times(0x0a), vec![6250]);
        assert!(log.both_directions_on().is_empty());
    }

    #[test]
    fn all_off_from_finds_the_first_quiet_time() {
        let log = PinLog::parse(LOG).expect("parses");
        // At 2 ms base and wrist are on; wrist goes off at 3, base at 4.
        assert_eq!(log.all_off_from(2_000_000), Some(4_000_000));
        // At 5 ms nothing is on.
        assert_eq!(log.all_off_from(5_000_000), Some(5_000_000));
        let still_on = PinLog::parse("PIN 1 10 elbow- 1\n").expect("parses");
        assert_eq!(still_on.all_off_from(0), Some(0));
        assert_eq!(still_on.all_off_from(10), None);
    }

    #[test]
    fn both_directions_on_is_reported() {
        let log = PinLog::parse("PIN 1 10 elbow+ 1\nPIN 2 20 elbow- 1\nPIN 3 30 elbow+ 0\n")
            .expect("parses");
        assert_eq!(log.both_directions_on(), vec![(2, 20)]);
    }

    #[test]
    fn a_failed_build_says_what_to_install() {
        let dir = tempfile::tempdir().expect("temp dir");
        let err = build(dir.path()).expect_err("no Makefile there");
        let msg = err.to_string();
        assert!(matches!(
            err,
            FirmwareError::MakeFailed { .. } | FirmwareError::MakeSpawn { .. }
        ));
        assert!(msg.contains("scripts/setup.sh"), "{msg}");
        assert!(msg.contains(&dir.path().display().to_string()), "{msg}");
    }

    #[test]
    fn pin_names_round_trip() {
        for (m, name) in MOTOR_NAMES.iter().enumerate() {
            assert_eq!(
                Pin::from_name(&format!("{name}+")),
                Some(Pin::Motor { motor: m, dir: 1 })
            );
            assert_eq!(
                Pin::from_name(&format!("{name}-")),
                Some(Pin::Motor { motor: m, dir: -1 })
            );
        }
        assert_eq!(Pin::from_name("led"), Some(Pin::Led));
        assert_eq!(Pin::from_name("base"), None);
    }

    #[test]
    fn malformed_lines_name_their_line() {
        assert_eq!(
            PinLog::parse("PIN 1 10 elbow+ 1\nPIN 1 x elbow+ 1\n")
                .unwrap_err()
                .0,
            2
        );
        assert!(PinLog::parse("PIN 1 10 knee+ 1\n").is_err());
        assert!(PinLog::parse("PIN 1 10 led 2\n").is_err());
        assert!(PinLog::parse("BEEP 1 2\n").is_err());
        assert!(PinLog::parse("RX 1 2 0a extra\n").is_err());
    }
}
