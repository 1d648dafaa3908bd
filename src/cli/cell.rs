//! The cell's commands that drive the arm: `repeatability` and
//! `calibrate motors` (and, with the vision layer, `dry-run` and `pick`).
//! Each either opens a real serial port (`--port`) or starts the simulated
//! device on a pseudo-terminal in this process (`--sim`), so the real serial
//! code path runs either way.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use clap::Args;
use serde_json::json;

use pickcell::arm::ArmModel;
use pickcell::arm::Joints;
use pickcell::arm::motion::MotorModel;
use pickcell::cell::drive::LinkDriver;
use pickcell::cell::eyes::MarkerCamera;
use pickcell::cell::marker_cal::MarkerProbe;
use pickcell::cell::marker_plan::marker_plan;
use pickcell::cell::measure::{
    CalibrationPlan, ClosedLoop, JointProbe, MotorCalibration, RepeatSpec, TipProbe,
    calibrate_motors, repeatability, repeatability_closed_loop,
};
use pickcell::cell::operator_probe::OperatorProbe;
use pickcell::config::motors::MotorsFile;
use pickcell::config::{CellConfig, MOTOR_NAMES};
use pickcell::link::clock::SystemClock;
#[cfg(feature = "sim")]
use pickcell::sim::device::SimHandle;

/// A build without the simulator has no twin: `Arm::sim` is always `None`.
#[cfg(not(feature = "sim"))]
pub enum SimHandle {}

use super::load_config;
use super::operator::{self, HomeConfirm};

pub type SerialDriver = LinkDriver<serialport::TTYPort, SystemClock>;

/// Where the arm is: a real port, or a simulated device started here.
#[derive(Args, Debug, Clone)]
pub struct ArmTarget {
    /// Serial port of the device
    #[cfg_attr(
        feature = "sim",
        arg(long, value_name = "PATH", conflicts_with = "sim")
    )]
    #[cfg_attr(not(feature = "sim"), arg(long, value_name = "PATH"))]
    pub port: Option<String>,
    /// Start the simulated device on a pty in this process
    #[cfg_attr(feature = "sim", arg(long))]
    #[cfg_attr(not(feature = "sim"), arg(skip))]
    pub sim: bool,
    /// Seed of the simulated twin (with --sim)
    #[cfg_attr(feature = "sim", arg(long, default_value_t = 1))]
    #[cfg_attr(not(feature = "sim"), arg(skip = 1u64))]
    pub seed: u64,
    /// Simulated motion runs this many times faster than real time (with
    /// --sim; at most 100)
    #[cfg_attr(feature = "sim", arg(long, default_value_t = 20.0, allow_hyphen_values = true, value_parser = super::num::sim_speed))]
    #[cfg_attr(not(feature = "sim"), arg(skip = 20.0), allow(dead_code))]
    pub speed: f64,
    /// Motor model from `calibrate motors` (default: the config's nominal model)
    #[arg(long, value_name = "FILE")]
    pub motors: Option<PathBuf>,
    /// The arm stands at its home pose: do not ask before the first move
    /// (later confirmations, between phases, are still asked at the terminal)
    #[arg(long)]
    pub home_confirmed: bool,
}

/// An open, HELLO'd link; keeps the simulated device alive when there is one.
pub struct Arm {
    pub driver: SerialDriver,
    pub sim: Option<SimHandle>,
    pub port: String,
    /// how the operator confirms the home pose (real ports only)
    confirm: HomeConfirm,
    /// set by Ctrl-C, which has sent the e-stop byte
    stopped: Arc<AtomicBool>,
}

impl Arm {
    /// Whether Ctrl-C stopped the run (the e-stop byte went out).
    pub fn interrupted(&self) -> bool {
        self.stopped.load(Ordering::SeqCst)
    }
}

/// Open the device: `--port`, or `--sim`, or the config's serial.port.
/// `later_homes`: the command asks the operator to re-home between phases.
/// Everything that needs no device is checked first (speed, whether the
/// operator can answer); then the port is opened once, Ctrl-C is wired to
/// the e-stop byte, HELLO, and a device latched in ESTOP or FAULT is refused.
pub fn open_arm(cfg: &CellConfig, t: &ArmTarget, later_homes: bool) -> Result<Arm> {
    let confirm = if t.sim {
        HomeConfirm::Given
    } else {
        HomeConfirm::check(t.home_confirmed, later_homes)?
    };
    let (port, sim) = if t.sim {
        let h = start_twin(cfg, t)?;
        (twin_port(&h), Some(h))
    } else {
        (
            t.port.clone().unwrap_or_else(|| cfg.serial.port.clone()),
            None,
        )
    };
    let operator::Guarded { link, stopped } = operator::open_guarded(cfg, &port)?;
    Ok(Arm {
        driver: LinkDriver::new(link),
        sim,
        port,
        confirm,
        stopped,
    })
}

/// Start the simulated device of `--sim` on a pty in this process.
#[cfg(feature = "sim")]
fn start_twin(cfg: &CellConfig, t: &ArmTarget) -> Result<SimHandle> {
    // the speed was checked by its parser (cli::num::sim_speed)
    pickcell::sim::device::spawn_pty(cfg, t.seed, t.speed).context("starting the simulated device")
}

#[cfg(not(feature = "sim"))]
fn start_twin(_cfg: &CellConfig, _t: &ArmTarget) -> Result<SimHandle> {
    bail!("--sim: this build has no simulator (built without the `sim` feature)")
}

#[cfg(feature = "sim")]
fn twin_port(h: &SimHandle) -> String {
    h.path.display().to_string()
}

#[cfg(not(feature = "sim"))]
fn twin_port(h: &SimHandle) -> String {
    match *h {}
}

/// The twin's operator puts the simulated arm at home by hand.
#[cfg(feature = "sim")]
fn twin_homes(h: &SimHandle, cfg: &CellConfig) {
    let mut cell = h.cell.lock().unwrap_or_else(|p| p.into_inner());
    cell.arm.set_joints(cfg.home);
}

#[cfg(not(feature = "sim"))]
fn twin_homes(h: &SimHandle, _cfg: &CellConfig) {
    match *h {}
}

/// The simulated camera looking at the twin.
#[cfg(feature = "sim")]
fn twin_camera(
    cfg: &CellConfig,
    h: &SimHandle,
    seed: u64,
) -> Result<Box<dyn pickcell::vision::FrameSource>> {
    Ok(Box::new(pickcell::sim::live::LiveSimCamera::new(
        pickcell::sim::camera::SimCamera::for_cell(cfg, 1)?,
        h.cell.clone(),
        seed,
    )))
}

#[cfg(not(feature = "sim"))]
fn twin_camera(
    _cfg: &CellConfig,
    h: &SimHandle,
    _seed: u64,
) -> Result<Box<dyn pickcell::vision::FrameSource>> {
    match *h {}
}

/// The operator puts the arm at its home pose and confirms. In simulation
/// the twin is put there by hand, as the real command asks a person to; on
/// a real arm the operator is asked at the terminal (the first time not,
/// with `--home-confirmed`).
pub fn operator_homes(arm: &mut Arm, cfg: &CellConfig) -> Result<()> {
    if let Some(h) = &arm.sim {
        twin_homes(h, cfg);
        return Ok(());
    }
    let first = std::mem::replace(&mut arm.confirm, HomeConfirm::Ask);
    first.first()
}

/// After an error of a command that drives the arm: Ctrl-C's e-stop is
/// reported as what it is (exit 130); other errors pass on.
fn finish_driving(arm: &Arm, r: Result<ExitCode>) -> Result<ExitCode> {
    match r {
        Err(e) if arm.interrupted() => {
            eprintln!(
                "pickcell: stopped by Ctrl-C ({e:#}): e-stop sent, motors off; the arm's pose is unknown: `pickcell reset --port {}` and re-home before the next run",
                arm.port
            );
            Ok(ExitCode::from(130))
        }
        r => r,
    }
}

/// `--localizer`, else the config's `localizer.kind`.
pub(crate) fn localizer_kind(
    cfg: &CellConfig,
    arg: Option<pickcell::config::LocalizerKind>,
) -> pickcell::config::LocalizerKind {
    arg.unwrap_or(cfg.localizer.kind)
}

/// The motor model: the config's nominal one or `--motors FILE`.
pub fn motor_model(cfg: &CellConfig, file: Option<&Path>) -> Result<MotorModel> {
    Ok(pickcell::config::motors::load_motor_model(cfg, file)?)
}

/// How the arm's pose is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ProbeKind {
    /// SIMULATOR ONLY: the twin's true pose (`SIM POSE`)
    #[cfg(feature = "sim")]
    Pose,
    /// the gripper marker seen by the calibrated camera (docs/marker.md)
    Marker,
    /// the operator measures the tip and types it in (repeatability only)
    Operator,
}

/// `--probe`, else SIM POSE with `--sim` and the marker on a real port.
fn probe_kind(t: &ArmTarget, arg: Option<ProbeKind>) -> ProbeKind {
    #[cfg(feature = "sim")]
    if t.sim {
        return arg.unwrap_or(ProbeKind::Pose);
    }
    let _ = t;
    arg.unwrap_or(ProbeKind::Marker)
}

/// A probe of either kind.
pub trait ArmProbe: JointProbe + TipProbe {}
impl<T: JointProbe + TipProbe> ArmProbe for T {}

/// What the marker probe needs that can fail before the device is opened:
/// the camera calibration and, on a real port, the camera itself.
pub struct MarkerSetup {
    pub map: pickcell::vision::calibration::TableMap,
    /// `None` with `--sim`: the simulated camera looks at the twin once it runs
    frames: Option<Box<dyn pickcell::vision::FrameSource>>,
}

/// The marker setup when `kind` is the marker, else `None`.
fn marker_setup(
    cfg: &CellConfig,
    t: &ArmTarget,
    kind: ProbeKind,
    camera: Option<&str>,
) -> Result<Option<MarkerSetup>> {
    if kind != ProbeKind::Marker {
        return Ok(None);
    }
    camera_setup(cfg, t, camera).map(Some)
}

/// The camera calibration and, on a real port, the camera itself (the
/// simulated camera looks at the twin once it runs).
fn camera_setup(cfg: &CellConfig, t: &ArmTarget, camera: Option<&str>) -> Result<MarkerSetup> {
    let map = pickcell::vision::calibration::TableMap::load(
        &cfg.camera.calibration,
        &cfg.camera.table_calibration,
    )?;
    let frames = if t.sim {
        None
    } else {
        Some(open_frames(cfg, camera)?)
    };
    Ok(MarkerSetup { map, frames })
}

/// The frames of a camera setup: the camera, or the simulated camera
/// looking at the twin.
fn setup_frames(
    cfg: &CellConfig,
    arm: &Arm,
    frames: Option<Box<dyn pickcell::vision::FrameSource>>,
    seed: u64,
) -> Result<Box<dyn pickcell::vision::FrameSource>> {
    Ok(match frames {
        Some(f) => f,
        None => {
            let h = arm.sim.as_ref().context("no camera for the marker")?;
            twin_camera(cfg, h, seed)?
        }
    })
}

/// A camera by `--camera` ([`pickcell::vision::source::open_camera_spec`]),
/// else the config's `[camera]`; the simulated camera cannot look at a
/// device in another process.
pub fn open_frames(
    cfg: &CellConfig,
    camera: Option<&str>,
) -> Result<Box<dyn pickcell::vision::FrameSource>> {
    use pickcell::config::CameraSource;
    use pickcell::vision::source::{open_camera_spec, open_configured_camera};
    Ok(match camera {
        Some(s) => open_camera_spec(s, cfg.camera.width_px, cfg.camera.height_px)?,
        None => match cfg.camera.source {
            CameraSource::Sim => bail!(
                "{}: camera.source is `sim`, which cannot look at a device in another process: give a real camera (--camera N) or pictures (the simulated cell runs with `dry-run` or `--sim`)",
                cfg.source.display()
            ),
            _ => Box::new(open_configured_camera(&cfg.camera)?),
        },
    })
}

/// The probe `kind` on `arm`; `marker` from [`marker_setup`] for the marker.
fn make_probe(
    cfg: &CellConfig,
    arm: &Arm,
    kind: ProbeKind,
    marker: Option<MarkerSetup>,
    seed: u64,
) -> Result<Box<dyn ArmProbe>> {
    Ok(match (kind, marker) {
        #[cfg(feature = "sim")]
        (ProbeKind::Pose, _) => {
            operator::refuse_sim_probe_on_real(&arm.driver.link.borrow(), "--probe pose")?;
            Box::new(arm.driver.sim_probe())
        }
        (ProbeKind::Operator, _) => Box::new(OperatorProbe::terminal()),
        (ProbeKind::Marker, Some(m)) => {
            let frames = setup_frames(cfg, arm, m.frames, seed)?;
            Box::new(MarkerProbe::new(cfg, frames, m.map))
        }
        (ProbeKind::Marker, None) => bail!("the marker probe needs its camera set up"),
    })
}

#[derive(Args, Debug)]
pub struct RepeatabilityArgs {
    /// Target in the table frame, cm (the SIFT paper's: 13,10)
    #[arg(long, value_name = "X,Y", default_value = "13,10", allow_hyphen_values = true, value_parser = parse_xy)]
    pub target: [f64; 2],
    /// Tip height at the target (cm above the table)
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true, value_parser = super::num::finite)]
    pub z: f64,
    /// How many moves (the SIFT paper: 12)
    #[arg(long, default_value_t = 12, allow_hyphen_values = true, value_parser = super::num::positive_count)]
    pub iterations: usize,
    #[command(flatten)]
    pub arm: ArmTarget,
    #[cfg_attr(
        feature = "sim",
        doc = "How the tip is measured (default: pose with --sim, marker on a port)"
    )]
    #[cfg_attr(
        not(feature = "sim"),
        doc = "How the tip is measured (default: marker)"
    )]
    #[arg(long, value_enum)]
    pub probe: Option<ProbeKind>,
    /// Camera for the marker: an index, a /dev/video* path, a network
    /// camera's snapshot URL (http://HOST:PORT/frame.jpg) or pictures
    #[cfg_attr(
        feature = "sim",
        doc = "(default: camera.source of the config; with --sim the simulated camera)"
    )]
    #[cfg_attr(not(feature = "sim"), doc = "(default: camera.source of the config)")]
    #[arg(long, value_name = "N|PATH|URL")]
    pub camera: Option<String>,
    /// Write report.json and repeatability.png here
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Correct each move with the camera's look at the markers, as the
    /// pick does (the pose estimator, docs/estimator.md); without it the
    /// test runs open loop, the SIFT paper's experiment
    #[arg(long)]
    pub closed_loop: bool,
    /// Print JSON
    #[arg(long)]
    pub json: bool,
}

fn parse_xy(s: &str) -> Result<[f64; 2], String> {
    let v: Vec<&str> = s.split(',').collect();
    if v.len() != 2 {
        return Err(format!("`{s}` is not X,Y"));
    }
    let x = v[0].trim().parse::<f64>().map_err(|e| format!("x: {e}"))?;
    let y = v[1].trim().parse::<f64>().map_err(|e| format!("y: {e}"))?;
    if !(x.is_finite() && y.is_finite()) {
        return Err(format!("`{s}` is not a finite position"));
    }
    Ok([x, y])
}

/// The SIFT paper's Table 3 experiment.
pub fn repeatability_cmd(a: RepeatabilityArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    if let Some(dir) = &a.report {
        super::check_writable_dir(dir, "--report")?;
    }
    let motors = motor_model(&cfg, a.arm.motors.as_deref())?;
    let kind = probe_kind(&a.arm, a.probe);
    if kind == ProbeKind::Operator && !std::io::IsTerminal::is_terminal(&std::io::stdin()) {
        bail!(
            "--probe operator: the operator types each tip position at a terminal, and standard input is not one; nothing moved"
        );
    }
    if a.closed_loop && kind == ProbeKind::Marker && !a.arm.sim {
        bail!(
            "--closed-loop corrects each move with the marker, so the marker cannot also judge it: measure with --probe operator on a real arm; nothing moved"
        );
    }
    // the cameras and their calibration before the device
    let marker = marker_setup(&cfg, &a.arm, kind, a.camera.as_deref())?;
    let closed = if a.closed_loop {
        let setup = camera_setup(&cfg, &a.arm, a.camera.as_deref())?;
        // where both balls are seen: the marker calibration's pose for the
        // gripper (only a cell with a finger marker has one)
        let reference = match cfg.marker.finger {
            Some(_) => Some(marker_plan(&cfg, &setup.map, &motors.cfg)?.poses[4]),
            None => None,
        };
        Some((setup, reference))
    } else {
        None
    };
    let mut arm = open_arm(&cfg, &a.arm, false)?;
    let r = run_repeatability(&cfg, &a, &motors, kind, marker, closed, &mut arm);
    finish_driving(&arm, r)
}

fn run_repeatability(
    cfg: &CellConfig,
    a: &RepeatabilityArgs,
    motors: &MotorModel,
    kind: ProbeKind,
    marker: Option<MarkerSetup>,
    closed: Option<(MarkerSetup, Option<Joints>)>,
    arm: &mut Arm,
) -> Result<ExitCode> {
    let mut probe = make_probe(cfg, arm, kind, marker, a.arm.seed)?;
    let mut eyes = match closed {
        Some((m, reference)) => {
            let frames = setup_frames(cfg, arm, m.frames, a.arm.seed.wrapping_add(1))?;
            Some((MarkerCamera::new(cfg, frames, m.map), reference))
        }
        None => None,
    };
    // the test starts from home: the operator puts the arm there
    operator_homes(arm, cfg)?;
    let spec = RepeatSpec {
        target_cm: a.target,
        z_cm: a.z,
        iterations: a.iterations,
    };
    let quiet = a.json;
    let progress = |i: usize, e: f64| {
        if !quiet {
            eprintln!("  move {i:>2}/{}: error {e:.3} cm", a.iterations);
        }
    };
    let r = match &mut eyes {
        Some((eyes, reference)) => {
            let look = ClosedLoop {
                eyes,
                steps: cfg.marker.servo_steps,
                tolerance_cm: cfg.marker.servo_tolerance_cm,
                reference: *reference,
            };
            repeatability_closed_loop(
                cfg,
                motors,
                &mut arm.driver,
                &mut probe,
                look,
                spec,
                progress,
            )?
        }
        None => repeatability(cfg, motors, &mut arm.driver, &mut probe, spec, progress)?,
    };
    let out = json!({
        "closed_loop": a.closed_loop,
        "target_cm": r.target_cm,
        "iterations": r.iterations,
        "errors_cm": r.errors_cm,
        "mean_error_cm": r.mean_error_cm,
        "max_error_cm": r.max_error_cm,
        "achieved_cm": r.achieved_cm,
        "port": arm.port,
        "probe": format!("{kind:?}").to_lowercase(),
        "motor_model": a.arm.motors.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "nominal".into()),
    });
    if let Some(dir) = &a.report {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let j = dir.join("report.json");
        std::fs::write(&j, serde_json::to_string_pretty(&out)?)
            .with_context(|| format!("{}: cannot write", j.display()))?;
        pickcell::plot::draw_repeatability(
            r.target_cm,
            &r.achieved_cm,
            r.mean_error_cm,
            &dir.join("repeatability.png"),
        )?;
    }
    if a.json {
        println!("{out}");
    } else {
        println!(
            "repeatability at ({:.1}, {:.1}) cm, {} moves from home, {}:",
            r.target_cm[0],
            r.target_cm[1],
            r.iterations,
            if a.closed_loop {
                "each corrected by the markers"
            } else {
                "open loop"
            }
        );
        println!(
            "{:>4}  {:>8} {:>8}  {:>8}",
            "move", "x cm", "y cm", "error cm"
        );
        for (i, (p, e)) in r.achieved_cm.iter().zip(&r.errors_cm).enumerate() {
            println!("{:>4}  {:>8.3} {:>8.3}  {:>8.3}", i + 1, p[0], p[1], e);
        }
        println!(
            "mean error {:.3} cm, max {:.3} cm (SIFT paper: mean 1.07, max 1.44)",
            r.mean_error_cm, r.max_error_cm
        );
        if let Some(dir) = &a.report {
            println!("wrote {}/report.json and repeatability.png", dir.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct CalibrateMotorsArgs {
    #[command(flatten)]
    pub arm: ArmTarget,
    #[cfg_attr(
        feature = "sim",
        doc = "How the joints are measured (default: pose with --sim, marker on a port)."
    )]
    #[cfg_attr(not(feature = "sim"), doc = "How the joints are measured.")]
    /// With the marker the gripper is measured by the finger ball
    /// ([marker] finger_colour); without one it keeps its timing from the
    /// config
    #[arg(long, value_enum)]
    pub probe: Option<ProbeKind>,
    /// Camera for the marker: an index, a /dev/video* path, a network
    /// camera's snapshot URL (http://HOST:PORT/frame.jpg) or pictures
    #[cfg_attr(
        feature = "sim",
        doc = "(default: camera.source of the config; with --sim the simulated camera)"
    )]
    #[cfg_attr(not(feature = "sim"), doc = "(default: camera.source of the config)")]
    #[arg(long, value_name = "N|PATH|URL")]
    pub camera: Option<String>,
    /// Where to write the measured motor model
    #[arg(long, value_name = "FILE", default_value = "calibration/motors.toml")]
    pub out: PathBuf,
    /// Also measure repeatability at (13, 10) cm before and after (with the same probe)
    #[arg(long)]
    pub check: bool,
    /// Print JSON
    #[arg(long)]
    pub json: bool,
}

/// The repeatability check of `calibrate motors --check`. An open-loop arm
/// can miss so far that the marker is not seen (or is hidden by the arm):
/// that check is then reported as not measured, and the operator re-homes.
fn check_repeatability(
    cfg: &CellConfig,
    motors: &MotorModel,
    arm: &mut Arm,
    probe: &mut Box<dyn ArmProbe>,
    spec: RepeatSpec,
    when: &str,
) -> Result<Option<pickcell::cell::measure::Repeatability>> {
    use pickcell::cell::measure::MeasureError;
    match repeatability(cfg, motors, &mut arm.driver, probe, spec, |_, _| {}) {
        Ok(r) => Ok(Some(r)),
        Err(MeasureError::Probe(e)) => {
            eprintln!("pickcell: warning: repeatability {when} calibration not measured: {e}");
            Ok(None)
        }
        Err(e) => Err(e.into()),
    }
}

/// Measure each joint's rate per direction, start lag and backlash.
pub fn calibrate_motors_cmd(a: CalibrateMotorsArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    if a.arm.port.is_none() && !a.arm.sim {
        bail!("calibrate motors: give --port PATH (a real device) or --sim (the simulated twin)");
    }
    let kind = probe_kind(&a.arm, a.probe);
    if kind == ProbeKind::Operator {
        bail!(
            "--probe operator: calibrate motors needs joint angles, which the operator cannot type in: use --probe marker (or pose with --sim)"
        );
    }
    let nominal = motor_model(&cfg, a.arm.motors.as_deref())?;
    // Everything that can fail without moving anything comes first: the
    // camera, its calibration and the poses, before the device is opened.
    let marker = marker_setup(&cfg, &a.arm, kind, a.camera.as_deref())?;
    let plan = match &marker {
        Some(m) => marker_plan(&cfg, &m.map, &nominal.cfg)?,
        None => CalibrationPlan::raised(&nominal.cfg),
    };
    let spec = RepeatSpec {
        target_cm: [13.0, 10.0],
        z_cm: 1.0,
        iterations: 12,
    };
    // the operator re-homes between phases only with --check
    let mut arm = open_arm(&cfg, &a.arm, a.check)?;
    let r = run_calibrate_motors(&cfg, &a, kind, &nominal, marker, plan, spec, &mut arm);
    finish_driving(&arm, r)
}

#[allow(clippy::too_many_arguments)]
fn run_calibrate_motors(
    cfg: &CellConfig,
    a: &CalibrateMotorsArgs,
    kind: ProbeKind,
    nominal: &MotorModel,
    marker: Option<MarkerSetup>,
    plan: CalibrationPlan,
    spec: RepeatSpec,
    arm: &mut Arm,
) -> Result<ExitCode> {
    let mut probe = make_probe(cfg, arm, kind, marker, a.arm.seed)?;
    // every phase starts from an established home pose
    operator_homes(arm, cfg)?;
    let before = if a.check {
        let r = check_repeatability(cfg, nominal, arm, &mut probe, spec, "before")?;
        operator_homes(arm, cfg)?;
        r
    } else {
        None
    };
    let quiet = a.json;
    if !quiet {
        eprintln!(
            "  measured by {}; pulses from (base, shoulder, elbow, wrist deg):",
            match kind {
                ProbeKind::Marker => "the gripper marker",
                _ => "SIM POSE",
            }
        );
        for (i, pose) in plan.poses.iter().enumerate().take(4) {
            let d = pose.to_deg_array();
            eprintln!(
                "    {:<9} ({:.0}, {:.0}, {:.0}, {:.0})",
                MOTOR_NAMES[i], d[0], d[1], d[2], d[3]
            );
        }
    }
    let model = ArmModel::from_config(cfg);
    let cal: MotorCalibration = calibrate_motors(
        &mut arm.driver,
        &mut probe,
        &model,
        nominal,
        &cfg.home,
        &plan,
        |m| {
            if !quiet {
                eprintln!("  calibrating {m} ...");
            }
        },
    )?;
    let measured = cal.apply(&nominal.cfg);
    MotorsFile::from_model(&measured).write(
        &a.out,
        &format!(
            "Motor model measured by `pickcell calibrate motors` on {}.\nUse it with --motors {}.",
            arm.port,
            a.out.display()
        ),
    )?;
    let calibrated = MotorModel::new(measured, cfg.limits);
    let after = if a.check {
        operator_homes(arm, cfg)?;
        check_repeatability(cfg, &calibrated, arm, &mut probe, spec, "after")?
    } else {
        None
    };
    if a.json {
        println!(
            "{}",
            json!({
                "out": a.out.display().to_string(),
                "fits": cal.fits,
                "start_lag_ms": cal.start_lag_ms,
                "probe": format!("{kind:?}").to_lowercase(),
                "refinement": cal.refinement,
                "home_sd_deg": cal.ended.map(|e| {
                    let sd = e.sd();
                    [0, 1, 2, 3].map(|i| sd[i].to_degrees())
                }),
                "poses_deg": plan.poses.map(|p| p.to_deg_array()),
                "repeatability_before_cm": before.as_ref().map(|r| r.mean_error_cm),
                "repeatability_after_cm": after.as_ref().map(|r| r.mean_error_cm),
            })
        );
    } else {
        println!(
            "{:<9} {:>10} {:>10} {:>8} {:>8} {:>9}",
            "motor", "up /s", "down /s", "lag+ ms", "lag- ms", "backlash"
        );
        for (i, f) in cal.fits.iter().enumerate() {
            let (k, unit) = if i < 4 {
                (180.0 / std::f64::consts::PI, "deg")
            } else {
                (1.0, "cm")
            };
            println!(
                "{:<9} {:>6.2} {unit:<3} {:>6.2} {unit:<3} {:>8.0} {:>8.0} {:>5.2} {unit}{}",
                MOTOR_NAMES[i],
                f.up_per_s * k,
                f.down_per_s * k,
                f.lag_up_ms,
                f.lag_down_ms,
                f.backlash * k,
                if f.measured {
                    ""
                } else {
                    "  (not measured: nominal kept)"
                }
            );
        }
        println!("wrote {}", a.out.display());
        if let Some(r) = &cal.refinement {
            println!(
                "fitted to all {} marker sightings, replaying every move from home: RMS {:.2} px",
                r.sightings, r.rms_px
            );
        }
        if let Some(e) = &cal.ended {
            let sd = e.sd();
            println!(
                "driven home by the pose estimate, which puts the arm there within (sd) base {:.1}, shoulder {:.1}, elbow {:.1}, wrist {:.1} deg: check it stands at home before `pick`",
                sd[0].to_degrees(),
                sd[1].to_degrees(),
                sd[2].to_degrees(),
                sd[3].to_degrees()
            );
        }
        let show = |r: &Option<pickcell::cell::measure::Repeatability>| {
            r.as_ref()
                .map(|r| {
                    format!(
                        "mean {:.3} cm, max {:.3} cm",
                        r.mean_error_cm, r.max_error_cm
                    )
                })
                .unwrap_or_else(|| "not measured".into())
        };
        if a.check {
            println!(
                "repeatability at (13, 10) cm, 12 moves: before {}; after {}",
                show(&before),
                show(&after)
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct PickArgs {
    /// Serial port of the device (default: serial.port of the config)
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Camera: a device index (0 = /dev/video0), a /dev/video* path, a
    /// network camera's snapshot URL (http://HOST:PORT/frame.jpg, one
    /// request a picture; other URLs open as video streams), or pictures (a
    /// file, glob or folder) for a check without a camera (default:
    /// camera.source of the config)
    #[arg(long, value_name = "N|PATH|URL")]
    pub camera: Option<String>,
    /// Pick cycles to run. Between cycles the arm goes from the place
    /// straight on to the next part, over the table; it goes home after a
    /// failure, when nothing is left to take, and after the last cycle
    #[arg(long, default_value_t = 1, allow_hyphen_values = true, value_parser = super::num::positive_count)]
    pub cycles: usize,
    /// Record the run to this MCAP file (frames, detections, pose, motor
    /// commands, protocol lines, states, cycles; docs/recorder.md)
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    #[command(flatten)]
    pub run: CycleArgs,
    /// The arm stands at its home pose: do not ask
    #[arg(long)]
    pub home_confirmed: bool,
}

/// What `pick` and `dry-run` share: how the cycle sees and how it drives.
#[derive(Args, Debug)]
pub struct CycleArgs {
    /// Localizer (default: localizer.kind of the config)
    #[arg(long, value_enum)]
    pub localizer: Option<pickcell::config::LocalizerKind>,
    /// Motor model from `calibrate motors` (default: the config's nominal one)
    #[arg(long, value_name = "FILE")]
    pub motors: Option<PathBuf>,
    /// Move one motor at a time (the baseline for cycle times)
    #[arg(long)]
    pub sequential: bool,
}

impl CycleArgs {
    /// The localizer: `--localizer`, else the config's.
    pub fn localizer(&self, cfg: &CellConfig) -> pickcell::config::LocalizerKind {
        localizer_kind(cfg, self.localizer)
    }

    /// Concurrent motors, or one at a time with `--sequential`.
    pub fn mode(&self) -> pickcell::arm::motion::PlanMode {
        if self.sequential {
            pickcell::arm::motion::PlanMode::Sequential
        } else {
            pickcell::arm::motion::PlanMode::Concurrent
        }
    }
}

/// The pick cycle against a real device. Ctrl-C sends the e-stop byte at
/// once (from the signal handler, on its own handle of the port), leaves the
/// motors off, reports where the cycle stopped and exits non-zero.
pub fn pick_cmd(a: PickArgs, config: Option<&Path>) -> Result<ExitCode> {
    let record = a.record.clone();
    super::recorded(record.as_deref(), || pick_session(a, config))
}

fn pick_session(a: PickArgs, config: Option<&Path>) -> Result<ExitCode> {
    use pickcell::cell::cycle::Cycle;
    use pickcell::cell::eyes::VisionEyes;
    use pickcell::cell::eyes::make_localizer;
    use pickcell::cell::state::Outcome;
    use pickcell::vision::calibration::TableMap;

    let cfg = load_config(config)?;
    // Everything that can fail without moving anything comes first: whether
    // the operator can confirm the home pose, the files, the camera.
    let confirm = HomeConfirm::check(a.home_confirmed, false)?;
    let motors = motor_model(&cfg, a.run.motors.as_deref())?;
    let kind = a.run.localizer(&cfg);
    let map = TableMap::load(&cfg.camera.calibration, &cfg.camera.table_calibration)?;
    let localizer = make_localizer(&cfg, kind, &map.camera)?;
    let source = open_frames(&cfg, a.camera.as_deref())?;
    let port = a.port.clone().unwrap_or_else(|| cfg.serial.port.clone());
    // Ctrl-C sends the e-stop byte on a second handle of the port
    let operator::Guarded { link, stopped } = operator::open_guarded(&cfg, &port)?;
    let eyes = VisionEyes::new(&cfg, source, localizer, map);
    let mut cycle = Cycle::new(&cfg, eyes, LinkDriver::new(link), SystemClock::new());
    cycle.set_motor_model(motors);
    cycle.mode = a.run.mode();
    confirm.first()?;
    if stopped.load(Ordering::SeqCst) {
        bail!("{port}: stopped by Ctrl-C before any motion (e-stop sent)");
    }
    cycle.confirm_home();
    let mut failed = false;
    for k in 1..=a.cycles {
        let r = cycle.run_cycle();
        let target = r
            .target
            .as_ref()
            .map(|t| {
                format!(
                    " {} at ({:.1}, {:.1}) cm",
                    cfg.classes[t.class].name, t.x_cm, t.y_cm
                )
            })
            .unwrap_or_default();
        println!(
            "cycle {k}/{}: {}{target}, {} moves, {:.1} s{}{}",
            a.cycles,
            r.outcome.as_str(),
            r.moves,
            r.timings.complete_ms / 1000.0,
            r.timings
                .lower_bound_ms
                .map(|b| format!(
                    " (the least the pick and place could take: {:.1} s)",
                    b / 1000.0
                ))
                .unwrap_or_default(),
            r.message
                .as_ref()
                .map(|m| format!(": {m}"))
                .unwrap_or_default()
        );
        if stopped.load(Ordering::SeqCst) {
            eprintln!(
                "pickcell: stopped by Ctrl-C in cycle {k} (state {:?}): e-stop sent, motors off; the arm's pose is unknown: `pickcell reset --port {port}` and re-home before the next run",
                cycle.state()
            );
            return Ok(ExitCode::from(130));
        }
        if r.outcome == Outcome::EStop {
            eprintln!(
                "pickcell: the device took an emergency stop in cycle {k} (its own e-stop, not this program; state {:?}): motors off; the arm's pose is unknown: check the arm, `pickcell reset --port {port}` and re-home before the next run",
                cycle.state()
            );
            return Ok(ExitCode::from(1));
        }
        if r.outcome != Outcome::Success {
            failed = true;
        }
        if !matches!(cycle.state(), pickcell::cell::state::CellState::Ready) {
            eprintln!(
                "pickcell: cycle {k} ended in state {:?}: motors off; re-home the arm before the next run",
                cycle.state()
            );
            return Ok(ExitCode::from(1));
        }
    }
    // the session ends with the arm at home, where the next one starts
    if let Some(r) = cycle.park().last() {
        eprintln!(
            "pickcell: the way home after the last cycle failed ({}): {}; motors off; bring the arm home by hand",
            r.outcome.as_str(),
            r.message.as_deref().unwrap_or("no message")
        );
        return Ok(ExitCode::from(1));
    }
    Ok(if failed {
        ExitCode::from(3)
    } else {
        ExitCode::SUCCESS
    })
}
