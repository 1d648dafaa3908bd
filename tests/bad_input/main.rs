//! The bad-input suite (issue 15): a table of commands an operator or an
//! integrator might type wrongly, each with the exit code it must give, a
//! phrase its message must contain, and what must not have happened: no
//! MOVE reached the device, no file written or overwritten.
//!
//! Each case runs the real `pickcell` binary. A case that needs a device
//! gets a simulated device on a pty in this test process (its move counter
//! is read afterwards) or the real AVR firmware in simavr (its pin log says
//! whether a motor ever ran). `{port}` in an argument is that device's pty,
//! `{tmp}` the case's own temporary folder.
//!
//! The cases live in one file per area (`cell.rs`, `vision.rs`, `arm.rs`,
//! `link.rs`); this file holds the runner.

#![cfg(feature = "sim")]

mod arm;
mod cell;
mod link;
mod vision;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

/// What stands on the other end of `--port`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Device {
    /// no device; `{port}` must not appear
    None,
    /// `pickcell::sim::device` on a pty in this process
    Sim,
    /// the simulated device, latched in ESTOP before the command runs
    SimEstop,
    /// the AVR firmware in simavr (`sim::firmware`)
    Firmware,
}

/// What the command reads on its standard input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// `/dev/null`: end of input at once, not a terminal
    Null,
    /// these bytes, then end of input (a pipe, not a terminal)
    Text(&'static str),
    /// a pseudo-terminal, on which these bytes are typed
    Terminal(&'static str),
}

/// Prepares the case's folder (files the command reads or must not touch).
pub type Setup = fn(&Path);

/// One bad input.
pub struct Case {
    pub name: &'static str,
    /// arguments after `pickcell`; `{port}` and `{tmp}` are replaced
    pub args: &'static [&'static str],
    pub device: Device,
    pub input: Input,
    /// the exit code it must give
    pub code: i32,
    /// a phrase stderr or stdout must contain (case-sensitive)
    pub says: &'static str,
    /// files under `{tmp}` that must not be created, changed or removed
    pub untouched: &'static [&'static str],
    pub setup: Option<Setup>,
    /// the control case of a refusal: the command must reach the device
    /// and move (at least one MOVE), so the suite shows that its checks
    /// let a right input through
    pub moves: bool,
}

impl Case {
    /// A case with no device, no input and nothing to prepare.
    pub const fn new(
        name: &'static str,
        args: &'static [&'static str],
        code: i32,
        says: &'static str,
    ) -> Case {
        Case {
            name,
            args,
            device: Device::None,
            input: Input::Null,
            code,
            says,
            untouched: &[],
            setup: None,
            moves: false,
        }
    }
    /// This input is right: the command must move the arm.
    pub const fn moves(mut self) -> Case {
        self.moves = true;
        self
    }
    pub const fn device(mut self, d: Device) -> Case {
        self.device = d;
        self
    }
    pub const fn input(mut self, i: Input) -> Case {
        self.input = i;
        self
    }
    pub const fn untouched(mut self, files: &'static [&'static str]) -> Case {
        self.untouched = files;
        self
    }
    pub const fn setup(mut self, s: Setup) -> Case {
        self.setup = Some(s);
        self
    }
}

/// A file's state, to tell whether a command touched it.
#[derive(Debug, PartialEq)]
enum FileState {
    Missing,
    Present {
        len: u64,
        modified: SystemTime,
        bytes: Vec<u8>,
    },
}

fn file_state(p: &Path) -> FileState {
    match std::fs::metadata(p) {
        Err(_) => FileState::Missing,
        Ok(m) => FileState::Present {
            len: m.len(),
            modified: m.modified().unwrap_or(SystemTime::UNIX_EPOCH),
            bytes: if m.is_file() {
                std::fs::read(p).unwrap_or_default()
            } else {
                Vec::new()
            },
        },
    }
}

/// The device a case runs against, and how to ask it whether it moved.
enum Running {
    None,
    Sim(pickcell::sim::device::SimHandle),
    Firmware(FirmwareRig),
}

struct FirmwareRig {
    sim: pickcell::sim::firmware::FirmwareSim,
    log: PathBuf,
    _dir: tempfile::TempDir,
}

fn firmware_build() -> &'static pickcell::sim::firmware::FirmwareBuild {
    use std::sync::OnceLock;
    static BUILD: OnceLock<Result<pickcell::sim::firmware::FirmwareBuild, String>> =
        OnceLock::new();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware");
    match BUILD.get_or_init(|| pickcell::sim::firmware::build(&dir).map_err(|e| e.to_string())) {
        Ok(b) => b,
        Err(e) => panic!("firmware build failed (needs the AVR toolchain and simavr): {e}"),
    }
}

impl Running {
    fn start(d: Device) -> Running {
        let cfg = pickcell::config::CellConfig::default_cell().expect("embedded config");
        match d {
            Device::None => Running::None,
            Device::Sim | Device::SimEstop => {
                let h = pickcell::sim::device::spawn_pty(&cfg, 3, 50.0).expect("sim device");
                if d == Device::SimEstop {
                    let mut port = pickcell::link::transport::open_serial(
                        &h.path.to_string_lossy(),
                        cfg.serial.baud,
                        2,
                    )
                    .expect("pty opens");
                    port.write_all(&[pickcell::link::protocol::ESTOP_BYTE])
                        .unwrap();
                    let t = Instant::now();
                    while h.device.lock().unwrap().state()
                        != pickcell::link::protocol::DeviceState::Estop
                    {
                        assert!(t.elapsed() < Duration::from_secs(5), "no e-stop latched");
                        std::thread::sleep(Duration::from_millis(5));
                    }
                }
                Running::Sim(h)
            }
            Device::Firmware => {
                let dir = tempfile::tempdir().unwrap();
                let log = dir.path().join("pins.log");
                let sim = pickcell::sim::firmware::FirmwareSim::start(
                    firmware_build(),
                    &log,
                    None,
                    Duration::from_secs(60),
                )
                .expect("firmware harness starts");
                Running::Firmware(FirmwareRig {
                    sim,
                    log,
                    _dir: dir,
                })
            }
        }
    }

    fn port(&self) -> Option<String> {
        match self {
            Running::None => None,
            Running::Sim(h) => Some(h.path.display().to_string()),
            Running::Firmware(f) => Some(f.sim.pty().display().to_string()),
        }
    }

    /// How many moves the device executed (sim), or how many times a
    /// motor pin switched a motor on (firmware).
    fn moves(&self) -> u64 {
        match self {
            Running::None => 0,
            Running::Sim(h) => h.device.lock().unwrap().counters().moves,
            Running::Firmware(f) => pickcell::sim::firmware::PinLog::read(&f.log)
                .map(|l| l.runs().len() as u64)
                .unwrap_or(0),
        }
    }
}

fn run_case(c: &Case) -> Result<(), String> {
    let tmp = tempfile::tempdir().map_err(|e| e.to_string())?;
    if let Some(s) = c.setup {
        s(tmp.path());
    }
    let before: Vec<_> = c
        .untouched
        .iter()
        .map(|f| file_state(&tmp.path().join(f)))
        .collect();
    let dev = Running::start(c.device);
    let port = dev.port();
    let args: Vec<String> = c
        .args
        .iter()
        .map(|a| {
            let mut a = a.replace("{tmp}", &tmp.path().display().to_string());
            if a.contains("{port}") {
                a = a.replace("{port}", port.as_deref().expect("case has a device"));
            }
            a
        })
        .collect();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pickcell"));
    cmd.current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(&args)
        .env("RUST_LOG", "off")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    // the terminal's master side stays open until the command ends
    let mut terminal = None;
    cmd.stdin(match c.input {
        Input::Null => Stdio::null(),
        Input::Text(_) => Stdio::piped(),
        Input::Terminal(_) => {
            let pair = pickcell::link::transport::pty_pair().map_err(|e| e.to_string())?;
            let slave = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .open(&pair.path)
                .map_err(|e| format!("{}: {e}", pair.path.display()))?;
            terminal = Some(pair);
            Stdio::from(slave)
        }
    });
    let mut child = cmd.spawn().map_err(|e| format!("spawn: {e}"))?;
    match c.input {
        Input::Text(t) => {
            let mut stdin = child.stdin.take().unwrap();
            let _ = stdin.write_all(t.as_bytes());
        }
        Input::Terminal(t) => {
            if let Some(pair) = terminal.as_mut() {
                let _ = pair.master.write_all(t.as_bytes());
            }
        }
        Input::Null => {}
    }
    let out = wait_with_timeout(child, Duration::from_secs(240))?;
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let code = out.status.code().unwrap_or(-1);
    let mut why = Vec::new();
    if code != c.code {
        why.push(format!("exit code {code}, want {}", c.code));
    }
    if !text.contains(c.says) {
        why.push(format!("the message does not say `{}`", c.says));
    }
    if text.contains("panicked") || text.contains("RUST_BACKTRACE") {
        why.push("it panicked".into());
    }
    let moves = dev.moves();
    if moves > 0 && !c.moves {
        why.push(format!("{moves} move(s) reached the device"));
    }
    if moves == 0 && c.moves {
        why.push("no move reached the device, though the input is right".into());
    }
    drop(terminal);
    for (f, b) in c.untouched.iter().zip(&before) {
        if file_state(&tmp.path().join(f)) != *b {
            why.push(format!("{f} was written, changed or removed"));
        }
    }
    if why.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "{}\n    output: {}",
            why.join("; "),
            text.trim().replace('\n', "\n            ")
        ))
    }
}

fn wait_with_timeout(
    mut child: std::process::Child,
    limit: Duration,
) -> Result<std::process::Output, String> {
    let t = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => return child.wait_with_output().map_err(|e| e.to_string()),
            Ok(None) if t.elapsed() > limit => {
                let _ = child.kill();
                let out = child.wait_with_output().map_err(|e| e.to_string())?;
                return Err(format!(
                    "hung for {} s: {}",
                    limit.as_secs(),
                    String::from_utf8_lossy(&out.stderr)
                ));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => return Err(e.to_string()),
        }
    }
}

fn run_all(cases: Vec<Case>) {
    let mut failed = Vec::new();
    let n = cases.len();
    for c in &cases {
        if let Err(e) = run_case(c) {
            failed.push(format!("  {}: {e}", c.name));
        }
    }
    assert!(
        failed.is_empty(),
        "{} of {n} bad inputs misbehaved:\n{}",
        failed.len(),
        failed.join("\n")
    );
}

#[test]
fn cell_cases() {
    run_all(cell::cases());
}

#[test]
fn vision_cases() {
    run_all(vision::cases());
}

#[test]
fn arm_cases() {
    run_all(arm::cases());
}

#[test]
fn link_cases() {
    run_all(link::cases());
}

#[test]
fn case_names_are_unique() {
    let mut names: Vec<&str> = cell::cases()
        .iter()
        .chain(&vision::cases())
        .chain(&arm::cases())
        .chain(&link::cases())
        .map(|c| c.name)
        .collect();
    let n = names.len();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), n, "two cases share a name");
}
