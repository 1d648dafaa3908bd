//! The dry run: the whole cell against its digital twin. The simulated
//! device runs on a pseudo-terminal (so the real serial code path runs), the
//! simulated camera renders the twin's table and arm, the shipped
//! calibration (or one made now against the simulated camera) maps pixels to
//! table cm, and N pick cycles run through the state machine. The twin's
//! truth is used only to score the run (true error, success), never to
//! control it.
//!
//! Between cycles the twin's "operator" empties the place spot (a bin) and,
//! when no object is left to pick, scatters a new set on the table. As with
//! `pick`, the arm is put at home once, at the start. Anything more the
//! operator does to the arm (put it back at home by hand with
//! `operator_rehome`, or clear the device and re-home it after a fault) is
//! an intervention, counted in the report.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::arm::estimate::TipSd;
use crate::arm::grasp::check_fits;
use crate::arm::motion::{MotorModel, PlanMode};
use crate::cell::cycle::{Cycle, CycleReport, CycleTimings};
use crate::cell::drive::LinkDriver;
use crate::cell::eyes::{VisionEyes, make_localizer};
use crate::cell::marker_cal::MarkerProbe;
use crate::cell::marker_plan::marker_plan;
use crate::cell::measure::{CalibrationPlan, JointProbe};
use crate::cell::state::{CellState, Outcome};
use crate::config::{CellConfig, LocalizerKind};
use crate::link::client::ConnectError;
use crate::link::clock::SystemClock;
use crate::sim::arm::{FingerClose, SimCell};
use crate::sim::camera::{RenderOptions, SimCamera, Surface, scatter_clutter};
use crate::sim::device::{SimError, spawn_pty};
use crate::sim::live::LiveSimCamera;
use crate::sim::world::{ScatterOptions, World};
use crate::vision::VisionError;
use crate::vision::calibration::TableMap;

#[derive(Debug, thiserror::Error)]
pub enum DryRunError {
    #[error("simulated device: {0}")]
    Sim(#[from] SimError),
    #[error(transparent)]
    Connect(#[from] ConnectError),
    #[error(transparent)]
    Vision(#[from] VisionError),
    #[error("{0}")]
    Setting(String),
}

/// What the dry run does.
#[derive(Debug, Clone)]
pub struct DryRunOptions {
    pub cycles: usize,
    /// seed of the twin (true arm parameters) and of the scattered objects
    pub seed: u64,
    /// seed of the simulated camera's true intrinsics and pose (the shipped
    /// calibration was made against camera seed 1)
    pub camera_seed: u64,
    pub localizer: LocalizerKind,
    pub speed: f64,
    pub mode: PlanMode,
    /// objects scattered at a time
    pub objects: usize,
    /// motor model (None: the config's nominal one)
    pub motors: Option<MotorModel>,
    /// table map to use (None: load the config's calibration files)
    pub map: Option<TableMap>,
    /// the operator puts the arm back at home by hand and confirms it before
    /// every cycle, an intervention each time (false, as `pick` runs: only
    /// once, at the start)
    pub operator_rehome: bool,
    /// measure the twin's motors first (`calibrate motors`) and use that model
    pub calibrate_motors: bool,
    /// measure them by the gripper marker through the simulated camera, as
    /// on a real arm (false: by `SIM POSE`)
    pub calibrate_by_marker: bool,
    /// classes scattered on the table (indices into the config's classes);
    /// empty: all
    pub classes: Vec<usize>,
    /// the operator lays each part within the angle of radial at which the
    /// gripper can take it ([`fit_spread_rad`]); false: any part within
    /// [`RADIAL_SPREAD_DEG`], so wide boxes are often left alone
    pub fit_layout: bool,
    /// the table's surface (None: the simulated camera's default, the
    /// plastic plate)
    pub surface: Option<Surface>,
    /// things on the table that are not parts (coins, paper, tape, screws,
    /// cables), laid once at the start as on a real bench
    pub distractors: usize,
}

/// The simulated camera of the dry run's cell: its true camera, the table's
/// surface and the clutter on it, and the arm's shadow on the table (as in
/// the training scenes and a real cell under its lamp).
fn cell_camera(cfg: &CellConfig, opts: &DryRunOptions) -> Result<SimCamera, DryRunError> {
    let mut camera = SimCamera::for_cell(cfg, opts.camera_seed)?;
    camera.options.arm_shadow = true;
    if let Some(s) = &opts.surface {
        camera.set_surface(s.clone())?;
    }
    camera.options.clutter = scatter_clutter(cfg, opts.distractors, opts.seed);
    Ok(camera)
}

/// The classes of the localizer's source paper: the SIFT paper's textured
/// boxes, the U-Net paper's four similar parts (those present in the config).
pub fn paper_classes(cfg: &CellConfig, kind: LocalizerKind) -> Vec<usize> {
    let names: &[&str] = match kind {
        LocalizerKind::Sift => &["battery", "matchbox", "card-reader"],
        LocalizerKind::Unet => &["aluminium", "plastic", "metal-a", "metal-b"],
    };
    cfg.classes
        .iter()
        .enumerate()
        .filter(|(_, c)| names.contains(&c.name.as_str()))
        .map(|(i, _)| i)
        .collect()
}

/// One cycle's line of the report.
#[derive(Debug, Clone, Serialize)]
pub struct CycleRow {
    pub cycle: usize,
    pub outcome: Outcome,
    pub class: Option<String>,
    /// where the controller aimed (table cm)
    pub target_cm: Option<[f64; 2]>,
    /// where the object truly was (table cm)
    pub true_cm: Option<[f64; 2]>,
    /// |target - truth| in the table plane (cm)
    pub error_cm: Option<f64>,
    pub attempts: u8,
    pub moves: usize,
    pub timings: CycleTimings,
    pub message: Option<String>,
    /// what the operator did to the arm or the device before this cycle,
    /// if anything (an intervention)
    pub intervention: Option<String>,
    /// the twin's true fingertips as the fingers began to close at the
    /// grasp, against the planned grasp point (truth, for scoring only)
    pub grasp_error: Option<GraspError>,
    /// the estimator's own uncertainty of the tip at that moment (sd), to
    /// judge whether it is honest
    pub grasp_sd: Option<TipSd>,
    /// the true fingertips at that close against where the estimate had
    /// them (what `grasp_sd` is the uncertainty of)
    pub estimate_error: Option<GraspError>,
    /// the NIS per degree of freedom of each marker look the estimate took
    pub marker_nis: Vec<f64>,
    /// corrective moves above the part and down at it
    /// ([`CycleReport::corrections`])
    pub corrections: [u32; 2],
}

/// Where the true fingertips were as the fingers began to close, less the
/// planned grasp point (cm), in the arm's frame at that point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GraspError {
    /// across the arm (tangential, + counter-clockwise seen from above)
    pub across_cm: f64,
    /// along the arm (radial, + away from the base)
    pub along_cm: f64,
    /// above the planned point (+ too high)
    pub height_cm: f64,
    /// the gripper's true pitch (deg; straight down is -90)
    pub pitch_deg: f64,
}

impl GraspError {
    /// The close of `closes` nearest `planned`, in the frame of the arm
    /// whose base stands at `base` (table cm).
    pub fn nearest(closes: &[FingerClose], planned: [f64; 3], base: [f64; 2]) -> Option<Self> {
        Self::nearest_against(closes, planned, planned, base)
    }

    /// The close of `closes` nearest `planned` (in three dimensions: the
    /// gripper also narrows at the approach, straight above the part, when
    /// the last part was wider), against the point `against`, in the
    /// arm's frame at `planned`.
    pub fn nearest_against(
        closes: &[FingerClose],
        planned: [f64; 3],
        against: [f64; 3],
        base: [f64; 2],
    ) -> Option<Self> {
        let c = closes.iter().min_by(|a, b| {
            let d = |c: &FingerClose| {
                (c.tip_cm[0] - planned[0])
                    .hypot(c.tip_cm[1] - planned[1])
                    .hypot(c.tip_cm[2] - planned[2])
            };
            d(a).total_cmp(&d(b))
        })?;
        let radial = (planned[1] - base[1]).atan2(planned[0] - base[0]);
        let (s, co) = radial.sin_cos();
        let (dx, dy) = (c.tip_cm[0] - against[0], c.tip_cm[1] - against[1]);
        Some(GraspError {
            across_cm: -dx * s + dy * co,
            along_cm: dx * co + dy * s,
            height_cm: c.tip_cm[2] - against[2],
            pitch_deg: c.pitch_rad.to_degrees(),
        })
    }
}

/// Means of the absolute grasp errors over the cycles that closed (cm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GraspErrorSummary {
    pub cycles: usize,
    pub mean_abs_across_cm: f64,
    pub mean_abs_along_cm: f64,
    pub mean_abs_height_cm: f64,
    /// share of the closes at which the true tip was within twice the
    /// estimator's sd of where the estimate had it, across, along and in
    /// height (an honest filter: about 95 % each)
    pub within_2sd: Option<[f64; 3]>,
}

/// The dry run's result.
#[derive(Debug, Clone, Serialize)]
pub struct DryRunReport {
    pub cycles: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// median complete cycle (arm time), s
    pub median_cycle_s: f64,
    /// median object recognition (capture + locate + map), ms
    pub median_locate_ms: f64,
    /// median over the cycles of the least arm time their pick and place
    /// could take ([`CycleTimings::lower_bound_ms`]), s
    pub median_lower_bound_s: Option<f64>,
    /// median over the cycles of the complete cycle over that bound
    pub median_ratio: Option<f64>,
    pub failures: BTreeMap<String, usize>,
    /// cycles before which the operator touched the arm or the device
    pub interventions: usize,
    /// the grasp errors' means (truth at closing against the plan)
    pub grasp_error: Option<GraspErrorSummary>,
    /// mean NIS per degree of freedom over every marker look the estimate
    /// took (about 1 for an honest filter; above it, overconfident)
    pub marker_nis_per_dof: Option<f64>,
    /// mean corrective moves a cycle that reached its grasp took above the
    /// part and down at it, and the share of those cycles whose first
    /// approach needed none above the part
    pub corrections: Option<CorrectionSummary>,
    /// whether the operator put the arm back at home before every cycle
    pub operator_rehome: bool,
    pub localizer: String,
    pub mode: String,
    pub speed: f64,
    pub seed: u64,
    /// the table's surface (a name, or a picture's path)
    pub surface: String,
    /// things on the table that are not parts
    pub distractors: usize,
    /// the motor calibration run first (`--calibrate-motors`), if any
    pub motor_calibration: Option<MotorCalibrationScore>,
    pub rows: Vec<CycleRow>,
}

/// The dry run's motor calibration, judged against the twin's truth (which
/// only the scoring sees).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotorCalibrationScore {
    pub probe: String,
    pub calibration: crate::cell::measure::MotorCalibration,
    /// per motor, measured rate over true rate minus 1 (%), up and down
    pub rate_error_pct: [[f64; 2]; crate::arm::MOTORS],
    /// where the calibration left the arm when it drove home, from its own
    /// estimate: the largest rotary joint's error (deg) and the tip's
    /// distance from home's (cm); and the truth's distance from the
    /// estimate in the estimate's sd, the largest over the rotary joints
    pub home_error: [f64; 3],
}

/// The twin's operator lays parts with their long axis within this angle of
/// radial, as a careful operator or a feeder would (wide boxes turned further
/// do not fit the 4.5 cm opening and are correctly left alone).
pub const RADIAL_SPREAD_DEG: f64 = 15.0;

/// Per class, how far from radial the operator lays it (rad): the largest
/// deviation at which its width across the fingers plus the grip margin
/// still fits the opening and the angle tolerance holds, less a quarter for
/// the localizer's angle error, at most [`RADIAL_SPREAD_DEG`].
pub fn fit_spread_rad(cfg: &CellConfig) -> Vec<f64> {
    let cap = RADIAL_SPREAD_DEG
        .to_radians()
        .min(cfg.grasp.angle_tolerance_rad);
    cfg.classes
        .iter()
        .map(|c| {
            let fits = |d: f64| check_fits(&cfg.grasp, cfg.limits.gripper_cm, c, d).is_ok();
            if !fits(0.0) {
                return 0.0;
            }
            if fits(cap) {
                return cap * 0.75;
            }
            let (mut lo, mut hi) = (0.0, cap);
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if fits(mid) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            lo * 0.75
        })
        .collect()
}

/// Objects the operator would consider "still to pick": outside the place zone.
/// How the twin's operator lays parts on the table: `objects` at a time,
/// of `classes` (empty: all), each with its long axis near the arm's
/// radial direction ([`RADIAL_SPREAD_DEG`]; tighter for wide boxes with
/// `fit_layout`, [`fit_spread_rad`]).
pub fn operator_layout(
    cfg: &CellConfig,
    objects: usize,
    classes: &[usize],
    fit_layout: bool,
) -> ScatterOptions {
    ScatterOptions {
        count: objects,
        classes: classes.to_vec(),
        radial_spread_rad: Some(RADIAL_SPREAD_DEG.to_radians()),
        class_spread_rad: if fit_layout {
            fit_spread_rad(cfg)
        } else {
            Vec::new()
        },
        ..ScatterOptions::default()
    }
}

/// The twin's operator's random draws (the layouts of the parts it lays),
/// the same for the dry run and `sim-device --camera-stream` of one seed.
pub fn operator_rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ 0xD2F_2C0FFEE)
}

fn lock(c: &Arc<Mutex<SimCell>>) -> std::sync::MutexGuard<'_, SimCell> {
    c.lock().unwrap_or_else(|p| p.into_inner())
}

/// What the dry run tells its caller as it goes.
#[derive(Debug, Clone, Copy)]
pub enum DryRunProgress<'a> {
    /// `--calibrate-motors`: motor `index` (of [`crate::arm::MOTORS`]) is
    /// being measured; `what` names it
    Calibrating { index: usize, what: &'a str },
    /// cycle `cycle` (from 1) ended
    Cycle { cycle: usize, row: &'a CycleRow },
}

/// The cell's eyes in a dry run: the simulated camera on the twin.
pub type DryRunEyes = VisionEyes<LiveSimCamera>;

/// The link's driver in a dry run: the real serial code on the twin's pty.
pub type DryRunDriver = LinkDriver<serialport::TTYPort, SystemClock>;

/// A dry run in progress: the twin on its pty, the cell against it, the
/// twin's operator and the rows so far. [`dry_run`] runs one to its end;
/// the console (`serve --dry-run`) runs it a cycle at a time.
pub struct DryRunCell {
    cfg: CellConfig,
    opts: DryRunOptions,
    handle: crate::sim::device::SimHandle,
    cycle: Cycle<DryRunEyes, DryRunDriver, SystemClock>,
    /// the dry run's own handle on the link: its operator resets the
    /// device after a fault; every MOVE goes through the cycle's gate
    device: crate::cell::drive::SharedLink<serialport::TTYPort, SystemClock>,
    /// a second handle of the port, for an e-stop from another thread
    estop_port: Option<serialport::TTYPort>,
    rng: ChaCha8Rng,
    scatter: ScatterOptions,
    rows: Vec<CycleRow>,
    calibration: Option<MotorCalibrationScore>,
    /// what the operator did before the next cycle, if anything
    intervention: Option<String>,
    last_report: Option<CycleReport>,
}

/// Run the dry run; `progress` hears of each motor calibrated and each cycle.
pub fn dry_run(
    cfg: &CellConfig,
    opts: &DryRunOptions,
    mut progress: impl FnMut(DryRunProgress<'_>),
) -> Result<DryRunReport, DryRunError> {
    let mut cell = DryRunCell::start(cfg, opts, &mut progress)?;
    for k in 0..opts.cycles {
        let row = cell.run_cycle();
        progress(DryRunProgress::Cycle { cycle: k + 1, row });
    }
    Ok(cell.finish())
}

impl DryRunCell {
    /// Start the twin and connect to it, calibrate the motors when asked,
    /// lay the parts out and confirm the home pose; `progress` hears of
    /// each motor calibrated.
    pub fn start(
        cfg: &CellConfig,
        opts: &DryRunOptions,
        mut progress: impl FnMut(DryRunProgress<'_>),
    ) -> Result<DryRunCell, DryRunError> {
        if !(opts.speed.is_finite() && opts.speed > 0.0) {
            return Err(DryRunError::Setting(format!(
                "speed must be a positive number, got {}",
                opts.speed
            )));
        }
        let handle = spawn_pty(cfg, opts.seed, opts.speed)?;
        let port = handle.path.display().to_string();
        let tty = crate::link::transport::open_serial(&port, cfg.serial.baud, 2)
            .map_err(|e| DryRunError::Connect(e.into()))?;
        // a second handle of the same port, opened before HELLO, for an e-stop
        // sent from another thread (the console's)
        let estop_port = tty.try_clone_native().ok();
        let link = crate::link::client::connect_tty(tty, &port, &cfg.serial)
            .map_err(|e| DryRunError::Connect(e.into()))?;
        let map = match &opts.map {
            Some(m) => m.clone(),
            None => TableMap::load(&cfg.camera.calibration, &cfg.camera.table_calibration)?,
        };
        let camera = cell_camera(cfg, opts)?;
        let eyes = VisionEyes::new(
            cfg,
            LiveSimCamera::new(camera, handle.cell.clone(), opts.seed),
            make_localizer(cfg, opts.localizer, &map.camera)?,
            map,
        );
        let mut driver = LinkDriver::new(link);
        let device = driver.link.clone();
        let mut motors = opts.motors.clone();
        let mut calibration = None;
        if opts.calibrate_motors {
            let nominal = motors
                .clone()
                .unwrap_or_else(|| MotorModel::new(cfg.motors, cfg.limits));
            let arm = crate::arm::ArmModel::from_config(cfg);
            let failed = |e: crate::cell::measure::MeasureError| {
                DryRunError::Setting(format!("motor calibration: {e}"))
            };
            let (mut probe, plan): (Box<dyn JointProbe>, CalibrationPlan) =
                if opts.calibrate_by_marker {
                    // a second view of the same camera, with its own sensor noise
                    let mut frames = LiveSimCamera::new(
                        cell_camera(cfg, opts)?,
                        handle.cell.clone(),
                        opts.seed ^ 0x3A7C,
                    );
                    frames.origin = "sim-marker-probe".into();
                    let plan = marker_plan(cfg, &eyes.map, &nominal.cfg).map_err(failed)?;
                    (
                        Box::new(MarkerProbe::new(cfg, frames, eyes.map.clone())),
                        plan,
                    )
                } else {
                    (
                        Box::new(driver.sim_probe()),
                        CalibrationPlan::raised(&nominal.cfg),
                    )
                };
            let mut index = 0;
            let cal = crate::cell::measure::calibrate_motors(
                &mut driver,
                &mut probe,
                &arm,
                &nominal,
                &cfg.home,
                &plan,
                |what| {
                    progress(DryRunProgress::Calibrating { index, what });
                    index += 1;
                },
            )
            .map_err(failed)?;
            motors = Some(MotorModel::new(cal.apply(&nominal.cfg), cfg.limits));
            let truth = lock(&handle.cell).arm.params().rate;
            let mut err = [[0.0; 2]; crate::arm::MOTORS];
            for (i, e) in err.iter_mut().enumerate() {
                let f = &cal.fits[i];
                *e = [
                    (f.up_per_s / truth[i][0] - 1.0) * 100.0,
                    (f.down_per_s / truth[i][1] - 1.0) * 100.0,
                ];
            }
            let ended = lock(&handle.cell).arm.true_joints();
            let (a, b) = (ended.to_array(), cfg.home.to_array());
            let worst = (0..4).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max);
            let tip = (arm.tip_table(&ended) - arm.tip_table(&cfg.home)).norm();
            let sigmas = cal.ended.map_or(f64::NAN, |e| {
                let (m, sd) = (e.joints().to_array(), e.sd());
                (0..4)
                    .map(|i| (a[i] - m[i]).abs() / sd[i].max(1e-9))
                    .fold(0.0, f64::max)
            });
            calibration = Some(MotorCalibrationScore {
                home_error: [worst.to_degrees(), tip, sigmas],
                probe: if opts.calibrate_by_marker {
                    "marker".into()
                } else {
                    "pose".into()
                },
                calibration: cal,
                rate_error_pct: err,
            });
            // the operator puts the arm back at home after calibrating
            lock(&handle.cell).arm.set_joints(cfg.home);
        }
        let mut cycle = Cycle::new(cfg, eyes, driver, SystemClock::new());
        cycle.mode = opts.mode;
        cycle.speed = opts.speed;
        if let Some(m) = &motors {
            cycle.set_motor_model(m.clone());
        }
        let mut rng = operator_rng(opts.seed);
        let scatter = operator_layout(cfg, opts.objects, &opts.classes, opts.fit_layout);
        {
            let mut c = lock(&handle.cell);
            c.world = World::scatter(cfg, &scatter, &mut rng);
        }
        // The operator confirms the arm stands at home (the twin starts there).
        cycle.confirm_home();
        Ok(DryRunCell {
            cfg: cfg.clone(),
            opts: opts.clone(),
            handle,
            cycle,
            device,
            estop_port,
            rng,
            scatter,
            rows: Vec::new(),
            calibration,
            intervention: None,
            last_report: None,
        })
    }

    /// The cell's executor (its state, its choices).
    pub fn cycle(&self) -> &Cycle<DryRunEyes, DryRunDriver, SystemClock> {
        &self.cycle
    }

    /// The executor, to tell it what to pick.
    pub fn cycle_mut(&mut self) -> &mut Cycle<DryRunEyes, DryRunDriver, SystemClock> {
        &mut self.cycle
    }

    /// The second handle of the device's port, for an e-stop from another
    /// thread (once).
    pub fn take_estop_port(&mut self) -> Option<serialport::TTYPort> {
        self.estop_port.take()
    }

    /// Let another thread stop motion (the console's Stop):
    /// [`crate::link::client::ArmLink::set_interrupt`].
    pub fn set_interrupt(&mut self, flag: Arc<std::sync::atomic::AtomicBool>) {
        self.device.borrow_mut().set_interrupt(flag);
    }

    /// The twin's device, for what only a simulation can tell (tests,
    /// measurement): never for control.
    pub fn sim_device(&self) -> Arc<Mutex<crate::sim::device::SimDevice>> {
        self.handle.device.clone()
    }

    /// Another view of the cell's camera, with its own sensor noise and
    /// frames named `origin`, read out at `scale` of the camera's size
    /// ([`SimCamera::scaled`]): the console's live picture. It renders
    /// what the cell's camera would see at each moment.
    pub fn another_view(&self, origin: &str, scale: f64) -> Result<LiveSimCamera, DryRunError> {
        let camera = cell_camera(&self.cfg, &self.opts)?;
        let camera = if scale == 1.0 {
            camera
        } else {
            camera.scaled(scale)?
        };
        let mut v = LiveSimCamera::new(camera, self.handle.cell.clone(), self.opts.seed ^ 0x11FE);
        v.origin = origin.to_string();
        Ok(v)
    }

    /// The rows so far.
    pub fn rows(&self) -> &[CycleRow] {
        &self.rows
    }

    fn twin(&self) -> std::sync::MutexGuard<'_, SimCell> {
        lock(&self.handle.cell)
    }

    /// The operator clears the device and puts the arm at home by hand
    /// after a fault or an e-stop, and confirms it, as on a real cell
    /// (an intervention, counted in the next cycle's row). Returns what
    /// was done.
    pub fn operator_clears(&mut self) -> String {
        let after = match self.cycle.state() {
            CellState::Faulted { outcome } => outcome.as_str().to_string(),
            CellState::EStopped => "an e-stop".to_string(),
            s => format!("{s:?}"),
        };
        let what = format!("cleared the device and re-homed the arm by hand after {after}");
        self.twin().arm.set_joints(self.cfg.home);
        let reset = {
            let mut link = self.device.borrow_mut();
            // a device that rebooted has no session: greet it again first
            if link.info().is_none()
                && let Err(e) = link.hello()
            {
                tracing::warn!("dry run: HELLO after a fault: {e}");
            }
            link.reset()
        };
        if let Err(e) = reset {
            tracing::warn!("dry run: RESET after a fault: {e}");
        }
        if self.cycle.state() == CellState::EStopped {
            self.cycle.estop_cleared();
        }
        self.cycle.confirm_home();
        self.intervention = Some(what.clone());
        what
    }

    /// Run the next cycle: the twin's operator refills the table when it
    /// is empty, re-homes the arm first with `operator_rehome`, and clears
    /// the device after a fault; then the cycle runs and is scored.
    pub fn run_cycle(&mut self) -> &CycleRow {
        let cfg = self.cfg.clone();
        let k = self.rows.len();
        let before = {
            let refill_after = self.rows.last().is_some_and(|r: &CycleRow| {
                matches!(r.outcome, Outcome::NothingPickable | Outcome::NoObject)
            });
            let mut c = lock(&self.handle.cell);
            // the operator refills the table when it is empty or the cell
            // said there was nothing it could pick
            if c.world.away_from_place(&cfg) == 0 || refill_after {
                c.world = World::scatter(&cfg, &self.scatter, &mut self.rng);
            }
            c.world.clone()
        };
        if self.opts.operator_rehome && k > 0 && self.cycle.state() == CellState::Ready {
            // the operator puts the arm at home by hand and confirms it
            self.twin().arm.set_joints(cfg.home);
            self.cycle.confirm_home();
            self.intervention = Some("re-homed the arm by hand".to_string());
        }
        if !matches!(self.cycle.state(), CellState::Ready) {
            // After a fault the operator clears the device, puts the arm at
            // home by hand and confirms it, as on a real cell.
            self.operator_clears();
        }
        let r: CycleReport = self.cycle.run_cycle();
        {
            let c = self.twin();
            tracing::debug!(
                cycle = k + 1,
                outcome = r.outcome.as_str(),
                tip = ?c.arm.tip_table_cm(),
                held = ?c.arm.held(),
                world = ?c.world.objects.iter().map(|o| (o.class, (o.x_cm * 10.0).round() / 10.0, (o.y_cm * 10.0).round() / 10.0, (o.z_cm * 10.0).round() / 10.0)).collect::<Vec<_>>(),
                "dry run: the twin after the cycle"
            );
        }
        let mut row = score(&cfg, k + 1, &r, &before);
        row.intervention = self.intervention.take();
        let closes = self.twin().arm.take_closes();
        let base = [cfg.table.base_x_cm, cfg.table.base_y_cm];
        row.grasp_error = r
            .grasp_point_cm
            .and_then(|p| GraspError::nearest(&closes, p, base));
        // the same close against where the estimate had the tip
        row.estimate_error = r
            .grasp_point_cm
            .zip(r.grasp_estimate_cm)
            .and_then(|(p, e)| GraspError::nearest_against(&closes, p, e, base));
        self.last_report = Some(r);
        self.rows.push(row);
        // the operator empties the bin at the place spot
        self.twin().world.empty_place_spot(&cfg);
        &self.rows[k]
    }

    /// The last cycle's report, as the cell gave it.
    pub fn last_report(&self) -> Option<&CycleReport> {
        self.last_report.as_ref()
    }

    /// End the session: the arm goes home, the twin stops, the report.
    pub fn finish(mut self) -> DryRunReport {
        // the session ends with the arm at home
        if let Some(r) = self.cycle.park().last() {
            tracing::warn!(
                "dry run: the way home after the last cycle failed ({}): {}",
                r.outcome.as_str(),
                r.message.as_deref().unwrap_or("no message")
            );
        }
        let DryRunCell {
            opts,
            handle,
            cycle,
            device,
            rows,
            calibration,
            ..
        } = self;
        drop(cycle);
        drop(device);
        handle.stop();
        let mut report = summarize(&opts, rows);
        report.motor_calibration = calibration;
        report
    }
}

/// Compare a cycle's target with the twin's truth before the cycle.
fn score(cfg: &CellConfig, k: usize, r: &CycleReport, before: &World) -> CycleRow {
    let target = r.target.as_ref();
    let truth = target.and_then(|t| {
        before
            .objects
            .iter()
            .filter(|o| o.class == t.class)
            .map(|o| ([o.x_cm, o.y_cm], (o.x_cm - t.x_cm).hypot(o.y_cm - t.y_cm)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    });
    CycleRow {
        cycle: k,
        outcome: r.outcome,
        class: target.and_then(|t| cfg.classes.get(t.class).map(|c| c.name.clone())),
        target_cm: target.map(|t| [t.x_cm, t.y_cm]),
        true_cm: truth.map(|t| t.0),
        error_cm: truth.map(|t| t.1),
        attempts: r.attempts,
        moves: r.moves,
        timings: r.timings,
        message: r.message.clone(),
        intervention: None,
        grasp_error: None,
        grasp_sd: r.grasp_sd,
        estimate_error: None,
        marker_nis: r.marker_nis.clone(),
        corrections: r.corrections,
    }
}

/// The marker's corrective moves over the cycles that reached their grasp.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CorrectionSummary {
    /// cycles counted (those that reached their grasp)
    pub cycles: usize,
    /// mean corrective moves above the part
    pub approach_mean: f64,
    /// mean corrective moves down at the part
    pub grasp_mean: f64,
    /// share of those cycles whose approach above the part needed none
    pub approach_none: f64,
    /// share whose approach needed at most one
    pub approach_at_most_one: f64,
}

fn summarize_corrections(rows: &[CycleRow]) -> Option<CorrectionSummary> {
    let c: Vec<[u32; 2]> = rows
        .iter()
        .filter(|r| r.grasp_error.is_some())
        .map(|r| r.corrections)
        .collect();
    if c.is_empty() {
        return None;
    }
    let n = c.len() as f64;
    let mean = |k: usize| c.iter().map(|v| f64::from(v[k])).sum::<f64>() / n;
    let share = |most: u32| c.iter().filter(|v| v[0] <= most).count() as f64 / n;
    Some(CorrectionSummary {
        cycles: c.len(),
        approach_mean: mean(0),
        grasp_mean: mean(1),
        approach_none: share(0),
        approach_at_most_one: share(1),
    })
}

fn summarize_grasp(rows: &[CycleRow]) -> Option<GraspErrorSummary> {
    let e: Vec<GraspError> = rows.iter().filter_map(|r| r.grasp_error).collect();
    if e.is_empty() {
        return None;
    }
    let mean =
        |f: fn(&GraspError) -> f64| e.iter().map(|g| f(g).abs()).sum::<f64>() / e.len() as f64;
    let judged: Vec<(GraspError, TipSd)> = rows
        .iter()
        .filter_map(|r| Some((r.estimate_error?, r.grasp_sd?)))
        .collect();
    let share = |f: fn(&GraspError, &TipSd) -> bool| {
        judged.iter().filter(|(g, s)| f(g, s)).count() as f64 / judged.len() as f64
    };
    let within_2sd = (!judged.is_empty()).then(|| {
        [
            share(|g, s| g.across_cm.abs() <= 2.0 * s.across_cm),
            share(|g, s| g.along_cm.abs() <= 2.0 * s.along_cm),
            share(|g, s| g.height_cm.abs() <= 2.0 * s.height_cm),
        ]
    });
    Some(GraspErrorSummary {
        cycles: e.len(),
        mean_abs_across_cm: mean(|g| g.across_cm),
        mean_abs_along_cm: mean(|g| g.along_cm),
        mean_abs_height_cm: mean(|g| g.height_cm),
        within_2sd,
    })
}

fn summarize(opts: &DryRunOptions, rows: Vec<CycleRow>) -> DryRunReport {
    let successes = rows
        .iter()
        .filter(|r| r.outcome == Outcome::Success)
        .count();
    let mut failures = BTreeMap::new();
    for r in rows.iter().filter(|r| r.outcome != Outcome::Success) {
        *failures.entry(r.outcome.as_str().to_string()).or_insert(0) += 1;
    }
    let cyc: Vec<f64> = rows
        .iter()
        .map(|r| r.timings.complete_ms / 1000.0)
        .collect();
    let loc: Vec<f64> = rows.iter().map(|r| r.timings.recognition_ms).collect();
    DryRunReport {
        cycles: rows.len(),
        successes,
        success_rate: if rows.is_empty() {
            0.0
        } else {
            successes as f64 / rows.len() as f64
        },
        median_cycle_s: crate::stats::median(&cyc).unwrap_or(0.0),
        median_locate_ms: crate::stats::median(&loc).unwrap_or(0.0),
        median_lower_bound_s: crate::stats::median(
            &rows
                .iter()
                .filter_map(|r| r.timings.lower_bound_ms)
                .map(|b| b / 1000.0)
                .collect::<Vec<_>>(),
        ),
        median_ratio: crate::stats::median(
            &rows
                .iter()
                .filter_map(|r| {
                    let b = r.timings.lower_bound_ms.filter(|b| *b > 0.0)?;
                    Some(r.timings.complete_ms / b)
                })
                .collect::<Vec<_>>(),
        ),
        failures,
        interventions: rows.iter().filter(|r| r.intervention.is_some()).count(),
        grasp_error: summarize_grasp(&rows),
        marker_nis_per_dof: {
            let v: Vec<f64> = rows
                .iter()
                .flat_map(|r| r.marker_nis.iter().copied())
                .collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        },
        corrections: summarize_corrections(&rows),
        operator_rehome: opts.operator_rehome,
        localizer: match opts.localizer {
            LocalizerKind::Sift => "sift".into(),
            LocalizerKind::Unet => "unet".into(),
        },
        mode: match opts.mode {
            PlanMode::Concurrent => "concurrent".into(),
            PlanMode::Sequential => "sequential".into(),
        },
        speed: opts.speed,
        seed: opts.seed,
        surface: opts
            .surface
            .as_ref()
            .map_or_else(|| RenderOptions::default().surface.name(), Surface::name),
        distractors: opts.distractors,
        motor_calibration: None,
        rows,
    }
}

/// Write `report.json`, `cycles.csv`, `timings.png` and `table.png` into `dir`.
pub fn write_report(
    cfg: &CellConfig,
    rep: &DryRunReport,
    dir: &Path,
) -> Result<Vec<PathBuf>, DryRunError> {
    let io = |p: &Path, e: std::io::Error| DryRunError::Setting(format!("{}: {e}", p.display()));
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let json = dir.join("report.json");
    let text = serde_json::to_string_pretty(rep)
        .map_err(|e| DryRunError::Setting(format!("report: {e}")))?;
    std::fs::write(&json, text).map_err(|e| io(&json, e))?;
    let csv = dir.join("cycles.csv");
    let mut s = String::from(
        "cycle,outcome,class,target_x_cm,target_y_cm,true_x_cm,true_y_cm,error_cm,attempts,moves,descriptors_ms,matching_ms,recognition_ms,picking_ms,placing_ms,pick_and_place_ms,complete_ms,message,intervention,grasp_across_cm,grasp_along_cm,grasp_height_cm,grasp_pitch_deg,grasp_sd_across_cm,grasp_sd_along_cm,grasp_sd_height_cm,lower_bound_ms,ratio,corrections_approach,corrections_grasp\n",
    );
    let f = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_default();
    for r in &rep.rows {
        let t = &r.timings;
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{:.1},{:.1},{:.1},{:.0},{:.0},{:.0},{:.0},\"{}\",\"{}\",{},{},{},{},{},{},{},{},{},{},{}\n",
            r.cycle,
            r.outcome.as_str(),
            r.class.clone().unwrap_or_default(),
            f(r.target_cm.map(|c| c[0])),
            f(r.target_cm.map(|c| c[1])),
            f(r.true_cm.map(|c| c[0])),
            f(r.true_cm.map(|c| c[1])),
            f(r.error_cm),
            r.attempts,
            r.moves,
            t.descriptors_ms,
            t.matching_ms,
            t.recognition_ms,
            t.picking_ms,
            t.placing_ms,
            t.pick_and_place_ms,
            t.complete_ms,
            r.message.clone().unwrap_or_default().replace('"', "'"),
            r.intervention.clone().unwrap_or_default(),
            f(r.grasp_error.map(|g| g.across_cm)),
            f(r.grasp_error.map(|g| g.along_cm)),
            f(r.grasp_error.map(|g| g.height_cm)),
            f(r.grasp_error.map(|g| g.pitch_deg)),
            f(r.grasp_sd.map(|g| g.across_cm)),
            f(r.grasp_sd.map(|g| g.along_cm)),
            f(r.grasp_sd.map(|g| g.height_cm)),
            t.lower_bound_ms.map(|b| format!("{b:.0}")).unwrap_or_default(),
            f(t.lower_bound_ms
                .filter(|b| *b > 0.0)
                .map(|b| t.complete_ms / b)),
            r.corrections[0],
            r.corrections[1],
        ));
    }
    std::fs::write(&csv, s).map_err(|e| io(&csv, e))?;
    let bars: Vec<crate::plot::TimingBar> = rep
        .rows
        .iter()
        .map(|r| {
            let t = &r.timings;
            let rec = t.recognition_ms / 1000.0;
            let pick = t.picking_ms / 1000.0;
            let place = t.placing_ms / 1000.0;
            crate::plot::TimingBar {
                label: r.cycle.to_string(),
                recognition_s: rec,
                picking_s: pick,
                placing_s: place,
                other_s: (t.complete_ms / 1000.0 - rec - pick - place).max(0.0),
                lower_bound_s: t.lower_bound_ms.map(|b| b / 1000.0),
            }
        })
        .collect();
    let timings = dir.join("timings.png");
    let failed: Vec<bool> = rep
        .rows
        .iter()
        .map(|r| r.outcome != Outcome::Success)
        .collect();
    crate::plot::draw_cycle_timings(
        &bars,
        &failed,
        &format!(
            "Cycle phases ({} localizer, {} moves), arm time",
            rep.localizer, rep.mode
        ),
        &timings,
    )
    .map_err(|e| DryRunError::Setting(e.to_string()))?;
    let marks: Vec<crate::plot::PickMark> = rep
        .rows
        .iter()
        .filter_map(|r| {
            Some(crate::plot::PickMark {
                target_cm: r.target_cm?,
                true_cm: r.true_cm,
                success: r.outcome == Outcome::Success,
            })
        })
        .collect();
    let table = dir.join("table.png");
    crate::plot::draw_table_picks(cfg, &marks, &table)
        .map_err(|e| DryRunError::Setting(e.to_string()))?;
    Ok(vec![json, csv, timings, table])
}

/// Re-run the integrator's calibration procedure against the simulated
/// camera, as `scripts/make-sim-calibration.sh` does with the CLI: 15
/// chessboard views (9x6, 25 mm) for the camera, a 9x6 board of 20 mm lying
/// at (7, 15) cm for the table.
pub fn recalibrate(cfg: &CellConfig, camera_seed: u64) -> Result<TableMap, DryRunError> {
    use crate::sim::camera::BoardPose;
    use crate::vision::calibration::{
        BoardOnTable, BoardSpec, calibrate_camera_views, calibrate_table_board,
    };
    let camera = SimCamera::for_cell(cfg, camera_seed)?;
    let spec = BoardSpec::parse("9x6", 25.0)?;
    let poses = camera.calibration_poses(9, 6, 2.5, 15, 1);
    let mut views = Vec::with_capacity(poses.len());
    for (i, p) in poses.iter().enumerate() {
        let m = camera.render_board(p, 1 + i as u64)?;
        views.push((format!("simulated board {}", i + 1), m));
    }
    let cam = calibrate_camera_views(&views, &spec, false)?;
    let table_spec = BoardSpec::parse("9x6", 20.0)?;
    let pose = BoardPose::flat(9, 6, 2.0, 7.0, 15.0);
    let m = camera.render_board(&pose, 1)?;
    let table = calibrate_table_board(
        &cam,
        &m,
        Path::new("simulated table board"),
        &BoardOnTable {
            board: table_spec,
            origin_cm: [7.0, 15.0],
            x_axis_deg: 0.0,
        },
    )?;
    Ok(TableMap::new(cam, table)?)
}

#[cfg(test)]
mod tests {
    use super::{FingerClose, GraspError};

    fn close(x: f64, y: f64, z: f64) -> FingerClose {
        FingerClose {
            tip_cm: [x, y, z],
            pitch_rad: -std::f64::consts::FRAC_PI_2,
        }
    }

    #[test]
    fn the_grasp_error_is_split_along_and_across_the_arm_at_the_nearest_close() {
        // straight ahead of the base (radial +x): along = dx, across = dy
        let closes = [close(30.0, 30.0, 5.0), close(11.0, 0.5, 0.3)];
        let e = GraspError::nearest(&closes, [10.0, 0.0, 0.0], [0.0, 0.0]).unwrap();
        assert!((e.along_cm - 1.0).abs() < 1e-12, "{e:?}");
        assert!((e.across_cm - 0.5).abs() < 1e-12, "{e:?}");
        assert!((e.height_cm - 0.3).abs() < 1e-12, "{e:?}");
        assert!((e.pitch_deg + 90.0).abs() < 1e-9, "{e:?}");
        // to the left (radial +y): counter-clockwise across is -x
        let e =
            GraspError::nearest(&[close(-0.5, 11.0, -0.2)], [0.0, 10.0, 0.0], [0.0, 0.0]).unwrap();
        assert!((e.along_cm - 1.0).abs() < 1e-12, "{e:?}");
        assert!((e.across_cm - 0.5).abs() < 1e-12, "{e:?}");
        assert!((e.height_cm + 0.2).abs() < 1e-12, "{e:?}");
        assert!(GraspError::nearest(&[], [0.0, 10.0, 0.0], [0.0, 0.0]).is_none());
    }

    #[test]
    fn a_narrowing_at_the_approach_above_the_part_is_not_the_grasp() {
        // the approach 5 cm straight above the planned point, the grasp
        // 3 mm off it on the table
        let closes = [close(10.0, 0.0, 5.0), close(10.3, 0.0, 0.1)];
        let e = GraspError::nearest(&closes, [10.0, 0.0, 0.0], [0.0, 0.0]).unwrap();
        assert!((e.height_cm - 0.1).abs() < 1e-12, "{e:?}");
        assert!((e.along_cm - 0.3).abs() < 1e-12, "{e:?}");
    }
}
