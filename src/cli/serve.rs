//! `serve`: the operator's console. A local web page shows the cell live
//! and runs it: Start, Pause (after this cycle), Stop (motors off now), a
//! large E-STOP, what to pick, and the cycle table as it grows
//! (docs/console.md). `--dry-run` runs it against the digital twin with
//! the dry run's options; `--port PATH --camera ...` runs a real cell.
//!
//! The controller runs the cell on this thread and takes the page's
//! requests between cycles; the console's server runs on its own thread,
//! and sends the e-stop byte itself, at once, on its own handle of the
//! port. Closing the page never starts or stops anything: the device's
//! watchdog stays the last line.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use serde_json::{Value, json};

use pickcell::arm::ArmModel;
use pickcell::cell::cycle::CycleReport;
use pickcell::cell::state::{CellState, Outcome};
use pickcell::config::CellConfig;
use pickcell::console::hub::Hub;
use pickcell::console::server::{Access, Command, EstopFn, ServerParts, SimStatusFn};
use pickcell::vision::calibration::TableMap;

use super::load_config;

#[derive(Args, Debug)]
#[cfg_attr(
    feature = "sim",
    command(mut_args(|a| {
        if super::dryrun::TWIN_ONLY.contains(&a.get_id().as_str()) {
            a.requires("dry_run")
        } else {
            a
        }
    }))
)]
pub struct ServeArgs {
    /// Address the page is served on. Any address but the loopback one
    /// needs --token or --token-file
    #[arg(long, value_name = "ADDR:PORT", default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Every control request must carry this token, at least 8 characters
    /// (the page asks for it, or takes it from `?token=` in its address)
    #[arg(long, value_name = "TEXT", conflicts_with = "token_file")]
    pub token: Option<String>,
    /// The token, read from this file (its first line)
    #[arg(long, value_name = "FILE")]
    pub token_file: Option<PathBuf>,
    /// The page only watches: no control requests at all
    #[arg(long)]
    pub view_only: bool,
    /// Camera frames a second sent to each page, at most
    #[arg(long, default_value_t = 5.0, allow_hyphen_values = true, value_parser = super::num::positive)]
    pub fps: f64,
    /// Start the cycles at once, without waiting for Start on the page
    #[arg(long)]
    pub start: bool,
    /// End when the cycles are done (default: keep serving the page, with
    /// the table, until Ctrl-C)
    #[arg(long)]
    pub exit_when_done: bool,
    /// Run against the digital twin, with the dry run's options (--seed,
    /// --speed, --surface and the others only the twin takes need it)
    #[cfg(feature = "sim")]
    #[arg(long)]
    pub dry_run: bool,
    /// Serial port of a real cell's device (default: serial.port of the
    /// config)
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// A real cell's camera (as `pick --camera`)
    #[arg(long, value_name = "N|PATH|URL")]
    pub camera: Option<String>,
    #[cfg(feature = "sim")]
    #[command(flatten)]
    pub dry: super::dryrun::DryRunArgs,
    #[cfg(not(feature = "sim"))]
    #[command(flatten)]
    pub real: RealArgs,
}

/// What a real cell's console takes where the dry run's options are not
/// built in.
#[cfg(not(feature = "sim"))]
#[derive(Args, Debug)]
pub struct RealArgs {
    /// Pick cycles to run
    #[arg(long, default_value_t = 1, allow_hyphen_values = true, value_parser = super::num::positive_count)]
    pub cycles: usize,
    /// Record the run to this MCAP file (docs/recorder.md)
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    #[command(flatten)]
    pub run: super::cell::CycleArgs,
}

/// The cell the console runs: the twin's or a real one.
pub trait ServedCell {
    /// The state machine's state.
    fn state(&self) -> CellState;
    /// Run one cycle: its report and its row for the table (JSON, with
    /// the cycle's number); None once the session has ended.
    fn run_cycle(&mut self) -> Option<(CycleReport, Value)>;
    /// The e-stop byte went out (the server sent it): the state machine
    /// hears of it, and the device is asked until it confirms.
    fn estopped(&mut self);
    /// The operator has cleared the cause, put the arm at home by hand and
    /// confirms it: the device is reset and the pose confirmed. Returns
    /// what was done.
    fn clear(&mut self) -> Result<String>;
    /// Take only these classes (indices; None: all).
    fn select(&mut self, classes: Option<Vec<usize>>);
    /// Pick the part nearest this table point next.
    fn prefer(&mut self, at_cm: [f64; 2]);
    /// The table map the cell's eyes use.
    fn map(&self) -> Option<&TableMap>;
    /// What the counters say (cycles, successes, failures, interventions).
    fn counters(&self) -> Value;
    /// End the session: the arm goes home, the report is written. Returns
    /// a line for the operator.
    fn finish(&mut self) -> Result<Option<String>>;
}

/// The counters of the cycles so far: outcome and whether the operator
/// intervened before each.
pub fn counters_of(rows: impl Iterator<Item = (Outcome, bool)>) -> Value {
    let (mut n, mut ok, mut touched) = (0, 0, 0);
    let mut failures = std::collections::BTreeMap::<String, usize>::new();
    for (o, intervened) in rows {
        n += 1;
        if o == Outcome::Success {
            ok += 1;
        } else {
            *failures.entry(o.as_str().to_string()).or_insert(0) += 1;
        }
        if intervened {
            touched += 1;
        }
    }
    json!({"cycles": n, "successes": ok, "failures": failures, "interventions": touched})
}

#[cfg(feature = "sim")]
/// The dry run's live picture is the twin seen by the cell's camera read
/// out at half its size in each direction (320x240 for the shipped
/// camera), as a preview stream is: the page draws it over its 640x480
/// view, the overlays at full size. The frames the cell itself looks at
/// reach the page at full size. Rendering the twin five times a second
/// at full size took 36 % of a served dry run's CPU samples (`perf`, with
/// the table's colours kept), at half size 12 %.
pub const LIVE_SCALE: f64 = 0.5;

#[cfg(feature = "sim")]
/// JPEG quality of the live picture's frames (smaller than the cell's
/// own, recorded at 85: there are many more of them).
const LIVE_JPEG_QUALITY: i32 = 70;

#[cfg(feature = "sim")]
/// A thread that takes a picture of the twin `fps` times a second, when
/// it has changed, and hands it on as the live picture (to the console
/// through the recorder's tap, and to the recording when one runs), until
/// the flag is set.
pub fn live_view(
    mut source: pickcell::sim::live::LiveSimCamera,
    fps: f64,
) -> Result<(Arc<AtomicBool>, std::thread::JoinHandle<()>)> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let period = Duration::from_secs_f64(1.0 / fps.clamp(0.1, 30.0));
    let thread = std::thread::Builder::new()
        .name("live-view".into())
        .spawn(move || {
            use opencv::core::Vector;
            give_way();
            let params =
                Vector::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, LIVE_JPEG_QUALITY]);
            let (mut shown, mut still) = (0u64, 0u64);
            while !flag.load(Ordering::SeqCst) {
                let t0 = std::time::Instant::now();
                match source.frame_if_changed() {
                    Ok(Some(f)) => {
                        shown += 1;
                        let mut buf = Vector::<u8>::new();
                        if let Ok(true) =
                            opencv::imgcodecs::imencode(".jpg", &f.image, &mut buf, &params)
                        {
                            let id = pickcell::cell::eyes::frame_id(&f);
                            pickcell::record::jpeg(&id, buf.as_slice());
                        }
                    }
                    Ok(None) => still += 1,
                    Err(e) => {
                        tracing::warn!("live view: {e}");
                        break;
                    }
                }
                if let Some(rest) = period.checked_sub(t0.elapsed()) {
                    std::thread::sleep(rest);
                }
            }
            tracing::debug!(
                shown,
                still,
                "live view: pictures rendered, and not (the twin had not changed)"
            );
        })
        .context("cannot start the live view's thread")?;
    Ok((stop, thread))
}

#[cfg(feature = "sim")]
/// The calling thread, and the threads it starts from now on, yield the
/// CPU to the cell's own (nice 10): the live picture is for the operator
/// and must not slow the cycles it shows. Linux keeps a nice value per
/// thread; where it cannot be set the thread runs as it was.
fn give_way() {
    // SAFETY: plain system calls on this thread's own id; no memory is
    // shared with them
    let rc = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, 10)
    };
    if rc != 0 {
        tracing::debug!(
            "live view: its priority stays as it was ({})",
            std::io::Error::last_os_error()
        );
    }
}

/// The e-stop through `port`, a second handle of the device's port: the
/// byte written at once, from whichever thread calls.
pub fn estop_on(port: serialport::TTYPort) -> EstopFn {
    let port = Mutex::new(port);
    Arc::new(move || {
        use std::io::Write;
        let mut p = port.lock().unwrap_or_else(|e| e.into_inner());
        p.write_all(&[pickcell::link::protocol::ESTOP_BYTE])
            .and_then(|()| p.flush())
            .map_err(|e| format!("the e-stop byte could not be written: {e}"))
    })
}

/// The console's token: `--token`, `--token-file`'s first line, or none;
/// an address off the loopback needs one.
fn token(a: &ServeArgs) -> Result<Option<String>> {
    let t = match (&a.token, &a.token_file) {
        (Some(t), _) => Some(t.trim().to_string()),
        (None, Some(p)) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("--token-file {}: cannot read it", p.display()))?;
            let first = text.lines().next().unwrap_or("").trim().to_string();
            if first.is_empty() {
                bail!("--token-file {}: the first line is empty", p.display());
            }
            Some(first)
        }
        (None, None) => None,
    };
    if let Some(t) = &t
        && t.len() < 8
    {
        bail!("--token: at least 8 characters, got {}", t.len());
    }
    if t.is_none() && !a.bind.ip().is_loopback() && !a.view_only {
        bail!(
            "--bind {}: an address others can reach needs --token or --token-file (or --view-only)",
            a.bind
        );
    }
    Ok(t)
}

pub fn serve_cmd(a: ServeArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    let access = Access {
        token: token(&a)?,
        view_only: a.view_only,
    };
    let interrupt = Arc::new(AtomicBool::new(false));
    let hub = Hub::new();
    let _tap = TapGuard::set(&hub);
    #[cfg(feature = "sim")]
    if a.dry_run {
        if a.port.is_some() || a.camera.is_some() {
            bail!("--dry-run runs the twin: --port and --camera are for a real cell");
        }
        let record = a.dry.record.clone();
        return super::recorded(record.as_deref(), || {
            let (cell, estop, sim) =
                super::dryrun::served_dry_run(&a.dry, &cfg, interrupt.clone(), a.fps)?;
            let cycles = a.dry.cycles;
            let parts = Parts {
                access,
                estop,
                sim_status: Some(sim),
                interrupt,
                cycles,
                hub,
            };
            run_console(&a, &cfg, Box::new(cell), parts)
        });
    }
    real_console(a, &cfg, access, interrupt, hub)
}

/// What the console is started with, beside the cell.
struct Parts {
    access: Access,
    estop: EstopFn,
    sim_status: Option<SimStatusFn>,
    /// the link's interrupt: set by Stop
    interrupt: Arc<AtomicBool>,
    cycles: usize,
    hub: Arc<Hub>,
}

/// The console's hub listens on the recorder's tap while this lives: from
/// before the port is opened, so that the page sees every line.
struct TapGuard;

impl TapGuard {
    fn set(hub: &Arc<Hub>) -> TapGuard {
        let hub = hub.clone();
        pickcell::record::set_tap(Some(Box::new(move |t, m| hub.on_record(t, m))));
        TapGuard
    }
}

impl Drop for TapGuard {
    fn drop(&mut self) {
        pickcell::record::set_tap(None);
    }
}

/// A real cell's console: the device on `--port`, the camera on
/// `--camera`; the operator confirms the home pose on the page (Clear)
/// before the first cycle.
fn real_console(
    a: ServeArgs,
    cfg: &CellConfig,
    access: Access,
    interrupt: Arc<AtomicBool>,
    hub: Arc<Hub>,
) -> Result<ExitCode> {
    #[cfg(feature = "sim")]
    let (record, cycles, run) = (a.dry.record.clone(), a.dry.cycles, &a.dry.run);
    #[cfg(not(feature = "sim"))]
    let (record, cycles, run) = (a.real.record.clone(), a.real.cycles, &a.real.run);
    super::recorded(record.as_deref(), || {
        let (cell, estop) = served_real_cell(
            cfg,
            run,
            a.port.as_deref(),
            a.camera.as_deref(),
            interrupt.clone(),
        )?;
        let parts = Parts {
            access,
            estop,
            sim_status: None,
            interrupt,
            cycles,
            hub,
        };
        run_console(&a, cfg, Box::new(cell), parts)
    })
}

/// Where the controller stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// waiting for Start
    Idle,
    Running,
    Paused,
    /// the cell is latched or faulted: waiting for the operator's Clear
    Halted,
    /// the cycles asked for are done
    Done,
}

impl Phase {
    /// The phase a console starts in: running with `--start`, else
    /// waiting for Start.
    fn first(start: bool) -> Phase {
        if start { Phase::Running } else { Phase::Idle }
    }

    fn name(self) -> &'static str {
        match self {
            Phase::Idle => "idle",
            Phase::Running => "running",
            Phase::Paused => "paused",
            Phase::Halted => "halted",
            Phase::Done => "done",
        }
    }
}

/// The state machine's state as the page shows it.
fn cell_name(s: CellState) -> String {
    match s {
        CellState::Faulted { outcome } => format!("Faulted ({})", outcome.as_str()),
        s => format!("{s:?}")
            .split([' ', '{', '('])
            .next()
            .unwrap_or("?")
            .to_string(),
    }
}

/// The calibration files in use, with when they were made and a warning
/// when one is missing or older than the cell file.
fn calibration_info(cfg: &CellConfig) -> Value {
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let config_time = modified(&cfg.source);
    let mut files = Vec::new();
    let mut add = |what: &str, p: &Path| {
        let t = modified(p);
        let made = t.map(|t| {
            let secs = t
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            format!("modified {} (Unix time {secs})", humantime(secs))
        });
        let residual = std::fs::read_to_string(p)
            .ok()
            .and_then(|text| residual_line(&text));
        let warning = match (t, config_time) {
            (None, _) => Some(format!(
                "missing: make it with `pickcell calibrate` before the cell runs ({})",
                p.display()
            )),
            (Some(t), Some(c)) if t < c => Some(format!(
                "older than the cell file {}: if the camera or the table moved, calibrate again",
                cfg.source.display()
            )),
            _ => None,
        };
        files.push(json!({"what": what, "path": p.display().to_string(), "made": made, "residual": residual, "warning": warning}));
    };
    add("camera", &cfg.camera.calibration);
    add("table", &cfg.camera.table_calibration);
    json!({ "files": files })
}

/// The first comment line of a calibration file that gives a residual or
/// reprojection error, if any.
fn residual_line(text: &str) -> Option<String> {
    text.lines()
        .map(|l| l.trim_start_matches(['#', ' ']).trim())
        .find(|l| {
            let l = l.to_ascii_lowercase();
            l.contains("rms") || l.contains("residual") || l.contains("reprojection")
        })
        .map(str::to_string)
}

/// A Unix time as `YYYY-MM-DD HH:MM UTC`.
fn humantime(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let (h, m) = ((secs % 86_400) / 3600, (secs % 3600) / 60);
    // civil date from days since 1970-01-01 (Howard Hinnant's algorithm)
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let mo = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(mo <= 2);
    format!("{y:04}-{mo:02}-{d:02} {h:02}:{m:02} UTC")
}

/// Draws the cell's estimates over its camera's picture.
struct CellProjector {
    model: ArmModel,
    marker: pickcell::config::MarkerConfig,
    map: TableMap,
}

impl CellProjector {
    fn new(cfg: &CellConfig, map: TableMap) -> CellProjector {
        CellProjector {
            model: ArmModel::from_config(cfg),
            marker: cfg.marker,
            map,
        }
    }
}

impl pickcell::console::hub::Projector for CellProjector {
    /// The estimated arm in pixels: base, shoulder, elbow, wrist and tip,
    /// and where the estimate puts the markers (the gripper's ball, the
    /// finger's).
    fn arm(&self, j: &[f64]) -> Option<Value> {
        let (model, map, marker) = (&self.model, &self.map, &self.marker);
        let a: [f64; 5] = j.try_into().ok()?;
        let joints = pickcell::arm::Joints::from_array(a);
        let caps = model.body_capsules(&joints);
        let mut pts = vec![caps.first()?.0];
        pts.extend(caps.iter().take(3).map(|c| c.1));
        let tip = model.tip_table(&joints);
        pts.push(tip);
        let px: Vec<[f64; 2]> = pts
            .iter()
            .filter_map(|p| map.project([p.x, p.y, p.z]))
            .collect();
        let ball = map.project(model.marker_table(&joints, marker.offset_cm));
        let finger = marker
            .finger
            .as_ref()
            .and_then(|f| map.project(model.finger_marker_table(&joints, f.radius_cm)));
        Some(json!({
            "arm_px": px,
            "tip_cm": [tip.x, tip.y, tip.z],
            "marker_px": ball,
            "finger_px": finger,
        }))
    }

    fn target(&self, target_cm: Option<[f64; 2]>, grasp_cm: Option<[f64; 3]>) -> Value {
        json!({
            "target_px": target_cm.map(|t| self.map.table_to_px(t)),
            "grasp_px": grasp_cm.and_then(|p| self.map.project(p)),
        })
    }
}

/// Serve the console and run the cell from it until the cycles are done
/// (with `--exit-when-done`) or Ctrl-C.
fn run_console(
    a: &ServeArgs,
    cfg: &CellConfig,
    mut cell: Box<dyn ServedCell>,
    parts: Parts,
) -> Result<ExitCode> {
    let Parts {
        access,
        estop,
        sim_status,
        interrupt,
        cycles,
        hub: parts_hub,
    } = parts;
    let hub = parts_hub;
    if let Some(map) = cell.map() {
        hub.set_projector(CellProjector::new(cfg, map.clone()));
    }
    let (tx, rx) = std::sync::mpsc::channel();
    let quit = Arc::new(AtomicBool::new(false));
    // set once the session has ended (the arm parked, the device left)
    let over = Arc::new(AtomicBool::new(false));
    {
        let q = quit.clone();
        let over = over.clone();
        let estop = estop.clone();
        // Ctrl-C: the e-stop byte first while the session runs, then the
        // controller ends
        ctrlc::set_handler(move || {
            if !over.load(Ordering::SeqCst) {
                let _ = estop();
            }
            q.store(true, Ordering::SeqCst);
        })
        .context("installing the Ctrl-C handler")?;
    }
    // what a page asks first is there before the console listens
    let names: Vec<String> = cfg.classes.iter().map(|c| c.name.clone()).collect();
    hub.publish("classes", json!({"classes": names, "selected": names}));
    hub.publish("calibration", calibration_info(cfg));
    let first = (Phase::first(a.start), cell.state());
    hub.publish("control", control_msg(first.0, first.1, 0, cycles));
    let server = pickcell::console::server::start(
        a.bind,
        ServerParts {
            hub: hub.clone(),
            commands: tx,
            estop,
            access,
            fps: a.fps,
            sim_status,
            interrupt: interrupt.clone(),
        },
    )?;
    eprintln!(
        "pickcell console: http://{}/ ({}); Ctrl-C sends the e-stop and ends",
        server.addr,
        if a.view_only {
            "view only"
        } else if a.token.is_some() || a.token_file.is_some() {
            "control needs the token"
        } else {
            "control from this machine only"
        }
    );
    let looped = Loop {
        hub: &hub,
        rx: &rx,
        quit: &quit,
        interrupt: &interrupt,
        cycles,
        start: a.start,
        published: first,
    };
    let result = looped.run(cfg, cell.as_mut());
    // the pages' requests are refused from now on
    drop(rx);
    if quit.load(Ordering::SeqCst) {
        // Ctrl-C sent the e-stop: the state machine hears of it, and
        // nothing is parked
        cell.estopped();
    }
    let finished = cell.finish();
    over.store(true, Ordering::SeqCst);
    match &finished {
        Ok(Some(line)) => {
            eprintln!("{line}");
            hub.alarm("info", &format!("the session has ended: {line}"), "");
        }
        Ok(None) => {}
        Err(e) => {
            eprintln!("pickcell: {e:#}");
            hub.alarm("error", &format!("the session's end: {e:#}"), "");
        }
    }
    if !a.exit_when_done && !quit.load(Ordering::SeqCst) {
        eprintln!("pickcell console: the cycles are done; the page stays up until Ctrl-C");
        while !quit.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let served = server.stop();
    eprintln!(
        "pickcell console: sent {} live pictures over {} page connections",
        served.frames, served.streams
    );
    finished?;
    result
}

/// The control phase as a page is sent it.
fn control_msg(phase: Phase, cell: CellState, done: usize, cycles: usize) -> Value {
    json!({"phase": phase.name(), "cell": cell_name(cell), "cycles_done": done, "cycles": cycles})
}

/// The controller's loop and what it reads.
struct Loop<'a> {
    hub: &'a Arc<Hub>,
    rx: &'a Receiver<Command>,
    quit: &'a AtomicBool,
    interrupt: &'a AtomicBool,
    cycles: usize,
    /// run at once, without waiting for Start
    start: bool,
    /// the control phase and cell state published before the console
    /// listened: not sent again until one of them changes
    published: (Phase, CellState),
}

impl Loop<'_> {
    /// Take the page's requests and run cycles until done or told to quit.
    fn run(&self, cfg: &CellConfig, cell: &mut dyn ServedCell) -> Result<ExitCode> {
        let Loop {
            hub,
            rx,
            quit,
            interrupt,
            cycles,
            start,
            published,
        } = *self;
        let mut phase = Phase::first(start);
        let mut done = 0usize;
        let mut last_sent: Option<(Phase, CellState)> = Some(published);
        let publish = |phase: Phase,
                       cell: &dyn ServedCell,
                       done: usize,
                       last: &mut Option<(Phase, CellState)>| {
            let now = (phase, cell.state());
            if *last != Some(now) {
                *last = Some(now);
                hub.publish("control", control_msg(phase, now.1, done, cycles));
            }
        };
        let mut failed = false;
        loop {
            if quit.load(Ordering::SeqCst) {
                hub.alarm(
                    "estop",
                    "Ctrl-C at the controller: e-stop sent, the console ends",
                    "look at the arm, clear the device with `pickcell reset`, and re-home it",
                );
                return Ok(ExitCode::from(130));
            }
            publish(phase, cell, done, &mut last_sent);
            let ready = cell.state() == CellState::Ready;
            let busy = phase == Phase::Running;
            let cmd = if busy && ready {
                rx.try_recv().ok()
            } else {
                match rx.recv_timeout(Duration::from_millis(100)) {
                    Ok(c) => Some(c),
                    Err(RecvTimeoutError::Timeout) => None,
                    Err(RecvTimeoutError::Disconnected) => return Ok(ExitCode::from(1)),
                }
            };
            if let Some(c) = cmd {
                match c {
                    Command::Start => match phase {
                        Phase::Halted => hub.alarm(
                            "warn",
                            "Start refused: the cell is stopped",
                            "put the arm at home by hand and press Clear first",
                        ),
                        Phase::Done => hub.alarm(
                            "info",
                            "the cycles asked for are done",
                            "start serve again for more",
                        ),
                        _ => {
                            // a Stop before holds until Start
                            interrupt.store(false, Ordering::SeqCst);
                            phase = Phase::Running
                        }
                    },
                    Command::Pause => {
                        // requests are taken between cycles: the one that
                        // ran has finished
                        if busy {
                            phase = Phase::Paused;
                        }
                    }
                    Command::Stop => {
                        // the server has stopped the motors through the link's
                        // interrupt; no more cycles until Start
                        hub.alarm(
                        "warn",
                        "Stop pressed: motors off, no move starts until Start",
                        "if a cycle was running, put the arm at home by hand and press Clear, then Start",
                    );
                        if phase != Phase::Done {
                            phase = if cell.state() == CellState::Ready {
                                Phase::Idle
                            } else {
                                Phase::Halted
                            };
                        }
                    }
                    Command::EStop => {
                        cell.estopped();
                        if phase != Phase::Done {
                            phase = Phase::Halted;
                        }
                    }
                    // only a stopped cell is cleared: a Clear while it runs
                    // would confirm a home pose the arm is not at
                    Command::Clear if cell.state() == CellState::Ready => hub.alarm(
                        "warn",
                        "Clear refused: the cell is not stopped",
                        "Clear confirms that the arm stands at home after a stop; press Stop or E-STOP first",
                    ),
                    Command::Clear => match cell.clear() {
                        Ok(what) => {
                            hub.alarm("info", &format!("cleared: {what}"), "press Start to go on");
                            if phase == Phase::Halted {
                                phase = Phase::Idle;
                            }
                        }
                        Err(e) => hub.alarm(
                            "error",
                            &format!("Clear failed: {e:#}"),
                            "check the device's cable and power, then press Clear again",
                        ),
                    },
                    Command::Classes(names) => {
                        let idx: Vec<usize> = names
                            .iter()
                            .filter_map(|n| cfg.classes.iter().position(|c| &c.name == n))
                            .collect();
                        let known: Vec<&str> =
                            idx.iter().map(|&i| cfg.classes[i].name.as_str()).collect();
                        cell.select(if idx.len() == cfg.classes.len() {
                            None
                        } else {
                            Some(idx)
                        });
                        hub.publish(
                            "classes",
                            json!({"classes": cfg.classes.iter().map(|c| c.name.clone()).collect::<Vec<_>>(), "selected": known}),
                        );
                    }
                    Command::PickAt(px) => {
                        let Some(cm) = cell.map().map(|m| m.px_to_table(px)) else {
                            continue;
                        };
                        cell.prefer(cm);
                        hub.alarm(
                            "info",
                            &format!(
                                "the part nearest ({:.1}, {:.1}) cm is picked next",
                                cm[0], cm[1]
                            ),
                            "click elsewhere to choose another",
                        );
                    }
                }
                continue;
            }
            if !busy {
                continue;
            }
            if !ready {
                phase = Phase::Halted;
                hub.alarm(
                    "error",
                    &format!("the cell is stopped ({})", cell_name(cell.state())),
                    "look at the arm, put it at its home pose by hand, then press Clear",
                );
                continue;
            }
            let Some((r, row)) = cell.run_cycle() else {
                phase = Phase::Done;
                continue;
            };
            done += 1;
            if r.outcome != Outcome::Success {
                failed = true;
                hub.alarm("warn", &alarm_text(&r), alarm_fix(r.outcome));
            }
            if r.marker_missed >= 3 {
                hub.alarm(
                    "warn",
                    &format!("marker not seen for {} looks", r.marker_missed),
                    "check the light, and that the gripper's marker ball is clean and in place",
                );
            }
            hub.publish("row", row);
            hub.publish("counters", cell.counters());
            if done >= cycles {
                phase = Phase::Done;
                publish(phase, cell, done, &mut last_sent);
                break;
            }
        }
        Ok(if failed {
            ExitCode::from(3)
        } else {
            ExitCode::SUCCESS
        })
    }
}

/// A failed cycle in plain words.
fn alarm_text(r: &CycleReport) -> String {
    format!(
        "cycle failed: {}{}",
        r.outcome.as_str().replace('_', " "),
        r.message
            .as_ref()
            .map(|m| format!(": {m}"))
            .unwrap_or_default()
    )
}

/// What an operator can do about a failed cycle.
fn alarm_fix(o: Outcome) -> &'static str {
    match o {
        Outcome::NoObject => "nothing was seen on the table: lay parts out, or check the light",
        Outcome::NothingPickable => {
            "the parts seen cannot be taken (too wide, out of reach, or in the place zone): lay them within reach"
        }
        Outcome::EStop => "look at the arm, put it at its home pose by hand, then press Clear",
        _ => "see the message; if the arm stopped, put it at home by hand and press Clear",
    }
}

/// A real cell as the console runs it: the device, the camera, the cycle.
pub struct ServedRealCell {
    cycle: pickcell::cell::cycle::Cycle<
        pickcell::cell::eyes::VisionEyes<Box<dyn pickcell::vision::FrameSource>>,
        pickcell::cell::drive::LinkDriver<serialport::TTYPort, pickcell::link::clock::SystemClock>,
        pickcell::link::clock::SystemClock,
    >,
    device:
        pickcell::cell::drive::SharedLink<serialport::TTYPort, pickcell::link::clock::SystemClock>,
    cfg: CellConfig,
    rows: Vec<(Outcome, bool)>,
    /// the operator cleared the device or confirmed home before the next
    /// cycle (after the first confirmation)
    intervention: Option<String>,
    confirmed_once: bool,
}

/// Open a real cell for the console: everything that can fail without
/// moving first (the motor model, the calibration, the localizer, the
/// camera), then the port, once, with a second handle for the e-stop, and
/// a device latched in ESTOP or FAULT refused. Nothing moves until the
/// operator confirms on the page that the arm stands at home.
fn served_real_cell(
    cfg: &CellConfig,
    run: &super::cell::CycleArgs,
    port: Option<&str>,
    camera: Option<&str>,
    interrupt: Arc<AtomicBool>,
) -> Result<(ServedRealCell, EstopFn)> {
    use pickcell::cell::eyes::{VisionEyes, make_localizer};
    let motors = super::cell::motor_model(cfg, run.motors.as_deref())?;
    let map = TableMap::load(&cfg.camera.calibration, &cfg.camera.table_calibration)?;
    let localizer = make_localizer(cfg, run.localizer(cfg), &map.camera)?;
    let source = super::cell::open_frames(cfg, camera)?;
    let port = port.map_or_else(|| cfg.serial.port.clone(), str::to_string);
    let tty = pickcell::link::transport::open_serial(&port, cfg.serial.baud, 2)?;
    let estop_port = tty
        .try_clone_native()
        .with_context(|| format!("{port}: cannot duplicate the port handle for the e-stop"))?;
    let mut link = pickcell::link::client::connect_tty(tty, &port, &cfg.serial)?;
    super::operator::refuse_latched(&link)?;
    link.set_interrupt(interrupt);
    let eyes = VisionEyes::new(cfg, source, localizer, map);
    let driver = pickcell::cell::drive::LinkDriver::new(link);
    let device = driver.link.clone();
    let mut cycle = pickcell::cell::cycle::Cycle::new(
        cfg,
        eyes,
        driver,
        pickcell::link::clock::SystemClock::new(),
    );
    cycle.set_motor_model(motors);
    cycle.mode = run.mode();
    Ok((
        ServedRealCell {
            cycle,
            device,
            cfg: cfg.clone(),
            rows: Vec::new(),
            intervention: None,
            confirmed_once: false,
        },
        estop_on(estop_port),
    ))
}

impl ServedCell for ServedRealCell {
    fn state(&self) -> CellState {
        self.cycle.state()
    }
    fn run_cycle(&mut self) -> Option<(CycleReport, Value)> {
        let r = self.cycle.run_cycle();
        let intervention = self.intervention.take();
        self.rows.push((r.outcome, intervention.is_some()));
        let row = json!({
            "cycle": self.rows.len(),
            "outcome": r.outcome,
            "class": r.target.as_ref().and_then(|t| self.cfg.classes.get(t.class)).map(|c| c.name.clone()),
            "target_cm": r.target.as_ref().map(|t| [t.x_cm, t.y_cm]),
            "attempts": r.attempts,
            "moves": r.moves,
            "timings": r.timings,
            "message": r.message,
            "intervention": intervention,
            "corrections": r.corrections,
        });
        Some((r, row))
    }
    fn estopped(&mut self) {
        self.cycle.emergency_stop();
    }
    fn clear(&mut self) -> Result<String> {
        let what = {
            let mut link = self.device.borrow_mut();
            let latched = link.estop_latched() || link.fault().is_some();
            if link.info().is_none() {
                link.hello()?;
            }
            if latched || self.cycle.state() != CellState::WaitHome {
                link.reset()?;
                "the device cleared (RESET) and the arm confirmed at home"
            } else {
                "the arm confirmed at home"
            }
        };
        if self.cycle.state() == CellState::EStopped {
            self.cycle.estop_cleared();
        }
        self.cycle.confirm_home();
        if self.confirmed_once {
            self.intervention = Some(what.to_string());
        }
        self.confirmed_once = true;
        Ok(what.to_string())
    }
    fn select(&mut self, classes: Option<Vec<usize>>) {
        self.cycle.select_classes(classes);
    }
    fn prefer(&mut self, at_cm: [f64; 2]) {
        self.cycle.prefer_next(Some(at_cm));
    }
    fn map(&self) -> Option<&TableMap> {
        Some(&self.cycle.eyes().map)
    }
    fn counters(&self) -> Value {
        counters_of(self.rows.iter().copied())
    }
    fn finish(&mut self) -> Result<Option<String>> {
        Ok(self.cycle.park().last().map(|r| {
            format!(
                "the way home after the last cycle failed ({}): {}; motors off; bring the arm home by hand",
                r.outcome.as_str(),
                r.message.as_deref().unwrap_or("no message")
            )
        }))
    }
}
