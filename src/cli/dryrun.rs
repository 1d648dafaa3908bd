//! `dry-run`: the main job on the embedded default, the whole cell against
//! its digital twin (with the `sim` feature only).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Args;
use serde_json::json;

use pickcell::arm::motion::MotorModel;
use pickcell::config::{CellConfig, MOTOR_NAMES};

use super::cell::motor_model;
use super::load_config;

/// How the dry run's motor calibration measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DryRunProbe {
    /// the gripper marker through the simulated camera, as on a real arm
    Marker,
    /// SIMULATOR ONLY: the twin's true pose
    Pose,
}

#[derive(Args, Debug)]
pub struct DryRunArgs {
    /// Pick cycles to run. Between cycles the arm goes from the place
    /// straight on to the next part, over the table; it goes home after a
    /// failure, when nothing is left to take, and after the last cycle
    #[arg(long, default_value_t = 3, allow_hyphen_values = true, value_parser = super::num::positive_count)]
    pub cycles: usize,
    /// Seed of the twin (true arm parameters) and of the scattered objects
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[command(flatten)]
    pub run: super::cell::CycleArgs,
    /// Simulated motion runs this many times faster than real time (the
    /// watchdog and protocol timeouts stay in wall time); reported times are
    /// arm time. At most 100 (docs/faults.md, "Simulation speed")
    #[arg(long, default_value_t = 10.0, allow_hyphen_values = true, value_parser = super::num::sim_speed)]
    pub speed: f64,
    /// Re-run the camera and table calibration against the simulated camera
    /// instead of using the shipped calibration files
    #[arg(long)]
    pub recalibrate: bool,
    /// Objects scattered on the table at a time
    #[arg(long, default_value_t = 4, allow_hyphen_values = true, value_parser = super::num::positive_count)]
    pub objects: usize,
    /// Classes to scatter, comma-separated, or `all` (default: the objects of
    /// the localizer's paper: SIFT's textured boxes, the U-Net's four parts)
    #[arg(long, value_name = "A,B,..")]
    pub classes: Option<String>,
    /// Calibrate the twin's motors first (as `calibrate motors --sim --probe
    /// marker` would: through the simulated camera) and use that model
    #[arg(long)]
    pub calibrate_motors: bool,
    /// How --calibrate-motors measures the joints
    #[arg(
        long,
        value_enum,
        default_value = "marker",
        value_name = "PROBE",
        requires = "calibrate_motors"
    )]
    pub motor_probe: DryRunProbe,
    /// Have the operator put the arm back at home by hand before every cycle,
    /// for comparison: each time is counted as an intervention (by default,
    /// as `pick` runs, the arm is put at home once, at the start)
    #[arg(long)]
    pub operator_rehome: bool,
    /// Record the run to this MCAP file (frames, detections, pose, motor
    /// commands, protocol lines, states, cycles; docs/recorder.md)
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Have the operator lay parts at any angle within 15 deg of radial, not
    /// only at angles the gripper can take (wide boxes are then often left alone)
    #[arg(long)]
    pub any_layout: bool,
    /// The table's surface: plastic-plate (the default), anti-slip-grey,
    /// anti-slip-green, wooden-slats, old-desk, carpet, a picture file, or a
    /// folder of pictures (one chosen by the seed)
    #[arg(long, value_name = "NAME|PICTURE")]
    pub surface: Option<String>,
    /// Things that are not parts (coins, paper, tape, screws, cables) lying
    /// on the table, laid once at the start
    #[arg(long, default_value_t = 0, allow_hyphen_values = true, value_parser = super::num::count)]
    pub distractors: usize,
    /// Write report.json, cycles.csv, timings.png and table.png here
    #[arg(long, value_name = "DIR", default_value = "report")]
    pub report: PathBuf,
    /// Print the summary as JSON on stdout
    #[arg(long)]
    pub json: bool,
}

/// The ids of the options only the twin takes: `serve` takes them only
/// with `--dry-run` (a real cell's console has no use for them).
pub const TWIN_ONLY: [&str; 13] = [
    "seed",
    "speed",
    "recalibrate",
    "objects",
    "classes",
    "calibrate_motors",
    "motor_probe",
    "operator_rehome",
    "any_layout",
    "surface",
    "distractors",
    "report",
    "json",
];

/// The whole cell against its digital twin.
pub fn dry_run_cmd(a: DryRunArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    let (surface, motors) = checked_inputs(&a, &cfg)?;
    let record = a.record.clone();
    super::recorded(record.as_deref(), || {
        dry_run_session(a, &cfg, surface, motors)
    })
}

/// What the dry run reads before anything is made: the table's surface,
/// the report folder (so that no run's results are lost), the motors file.
fn checked_inputs(
    a: &DryRunArgs,
    cfg: &CellConfig,
) -> Result<(Option<pickcell::sim::camera::Surface>, Option<MotorModel>)> {
    let surface = a
        .surface
        .as_deref()
        .map(|s| super::simcamera::surface_arg(s, a.seed))
        .transpose()?;
    super::check_writable_dir(&a.report, "--report")?;
    let motors = match &a.run.motors {
        Some(p) => Some(motor_model(cfg, Some(p))?),
        None => None,
    };
    Ok((surface, motors))
}

/// The dry run's options from its arguments.
fn dry_run_options(
    a: &DryRunArgs,
    cfg: &CellConfig,
    surface: Option<pickcell::sim::camera::Surface>,
    motors: Option<MotorModel>,
) -> Result<pickcell::sim::dryrun::DryRunOptions> {
    let localizer = a.run.localizer(cfg);
    let map = if a.recalibrate {
        if !a.json {
            eprintln!("calibrating the simulated camera and table ...");
        }
        Some(pickcell::sim::dryrun::recalibrate(cfg, 1)?)
    } else {
        None
    };
    let classes = match a.classes.as_deref() {
        None => pickcell::sim::dryrun::paper_classes(cfg, localizer),
        Some("all") => Vec::new(),
        Some(list) => list
            .split(',')
            .map(|n| {
                cfg.classes
                    .iter()
                    .position(|c| c.name == n.trim())
                    .with_context(|| {
                        format!(
                            "--classes: no class `{}` in {}",
                            n.trim(),
                            cfg.source.display()
                        )
                    })
            })
            .collect::<Result<Vec<_>>>()?,
    };
    Ok(pickcell::sim::dryrun::DryRunOptions {
        classes,
        cycles: a.cycles,
        seed: a.seed,
        camera_seed: 1,
        localizer,
        speed: a.speed,
        mode: a.run.mode(),
        objects: a.objects,
        motors,
        map,
        operator_rehome: a.operator_rehome,
        fit_layout: !a.any_layout,
        calibrate_motors: a.calibrate_motors,
        calibrate_by_marker: a.motor_probe == DryRunProbe::Marker,
        surface,
        distractors: a.distractors,
    })
}

/// The dry run, once its inputs are known good (the recording, if any,
/// started).
fn dry_run_session(
    a: DryRunArgs,
    cfg: &CellConfig,
    surface: Option<pickcell::sim::camera::Surface>,
    motors: Option<MotorModel>,
) -> Result<ExitCode> {
    use pickcell::sim::dryrun::{DryRunProgress, dry_run, write_report};
    let opts = dry_run_options(&a, cfg, surface, motors)?;
    let quiet = a.json;
    let bars = DryRunBars::new(quiet, a.calibrate_motors, a.cycles);
    let mut ok = 0;
    let rep = dry_run(cfg, &opts, |p| match p {
        DryRunProgress::Calibrating { index, what } => bars.calibrating(index, what),
        DryRunProgress::Cycle { cycle, row } => {
            if row.outcome == pickcell::cell::state::Outcome::Success {
                ok += 1;
            }
            bars.cycle(cycle, row.outcome.as_str(), ok);
        }
    });
    bars.finish();
    let rep = rep?;
    let files = write_report(cfg, &rep, &a.report)?;
    if a.json {
        println!(
            "{}",
            json!({
                "cycles": rep.cycles,
                "successes": rep.successes,
                "success_rate": rep.success_rate,
                "interventions": rep.interventions,
                "operator_rehome": rep.operator_rehome,
                "grasp_error": rep.grasp_error,
                "marker_nis_per_dof": rep.marker_nis_per_dof,
                "corrections": rep.corrections,
                "median_cycle_s": rep.median_cycle_s,
                "median_locate_ms": rep.median_locate_ms,
                "median_lower_bound_s": rep.median_lower_bound_s,
                "median_ratio": rep.median_ratio,
                "failures": rep.failures,
                "surface": rep.surface,
                "distractors": rep.distractors,
                "motor_calibration": rep.motor_calibration,
            })
        );
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(m) = &rep.motor_calibration {
        let errs: Vec<String> = (0..MOTOR_NAMES.len())
            .filter_map(|i| {
                let e = m.rate_error_pct.get(i)?;
                let kept = !m.calibration.fits.get(i)?.measured;
                Some(format!(
                    "{} {:+.1}/{:+.1}{}",
                    MOTOR_NAMES[i],
                    e[0],
                    e[1],
                    if kept { " (nominal kept)" } else { "" }
                ))
            })
            .collect();
        println!(
            "motors calibrated by {}{}; rates against the twin's truth (up/down %): {}; driven home, the arm truly stood {:.2} deg (largest joint), {:.2} cm (tip) from it, and at most {:.1} sd from its estimate",
            m.probe,
            m.calibration
                .refinement
                .map(|r| format!(" (RMS {:.2} px over {} sightings)", r.rms_px, r.sightings))
                .unwrap_or_default(),
            errs.join(", "),
            m.home_error[0],
            m.home_error[1],
            m.home_error[2]
        );
    }
    println!(
        "{:>5} {:<20} {:<12} {:>14} {:>11} {:>8} {:>8} {:>8} {:>8} {:>8} {:>6}",
        "cycle",
        "outcome",
        "object",
        "target cm",
        "locate err",
        "recog ms",
        "pick s",
        "place s",
        "cycle s",
        "least s",
        "ratio"
    );
    for r in &rep.rows {
        let t = &r.timings;
        println!(
            "{:>5} {:<20} {:<12} {:>14} {:>11} {:>8.0} {:>8.1} {:>8.1} {:>8.1} {:>8} {:>6}",
            r.cycle,
            r.outcome.as_str(),
            r.class.clone().unwrap_or_else(|| "-".into()),
            r.target_cm
                .map(|c| format!("({:.1}, {:.1})", c[0], c[1]))
                .unwrap_or_else(|| "-".into()),
            r.error_cm
                .map(|e| format!("{e:.2} cm"))
                .unwrap_or_else(|| "-".into()),
            t.recognition_ms,
            t.picking_ms / 1000.0,
            t.placing_ms / 1000.0,
            t.complete_ms / 1000.0,
            t.lower_bound_ms
                .map_or("-".into(), |b| format!("{:.1}", b / 1000.0)),
            t.lower_bound_ms
                .filter(|b| *b > 0.0)
                .map_or("-".into(), |b| format!("{:.2}", t.complete_ms / b)),
        );
        if r.outcome != pickcell::cell::state::Outcome::Success
            && let Some(m) = &r.message
        {
            println!("{:>5} why: {m}", "");
        }
        if let Some(i) = &r.intervention {
            println!("{:>5} before it the operator {i}", "");
        }
    }
    println!(
        "locate err: how far the aim was from where the part truly lay, in the table plane (the localization and calibration error, not the placement's)"
    );
    println!(
        "{} of {} cycles succeeded ({:.0} %), {} intervention{} ({}); median cycle {:.1} s (arm time, {} moves), median recognition {:.0} ms ({})",
        rep.successes,
        rep.cycles,
        rep.success_rate * 100.0,
        rep.interventions,
        if rep.interventions == 1 { "" } else { "s" },
        if rep.operator_rehome {
            "the operator re-homed the arm before every cycle"
        } else {
            "unattended: the arm was put at home once"
        },
        rep.median_cycle_s,
        rep.mode,
        rep.median_locate_ms,
        rep.localizer
    );
    if let (Some(b), Some(k)) = (rep.median_lower_bound_s, rep.median_ratio) {
        println!(
            "  the least arm time the pick and place could take (every leg with all motors at once, no trip home): median {b:.1} s; actual over it, median {k:.2}"
        );
    }
    println!(
        "  table: {}{}",
        rep.surface,
        match rep.distractors {
            0 => String::new(),
            n => format!(", with {n} things on it that are not parts"),
        }
    );
    for (why, n) in &rep.failures {
        println!("  {why}: {n}");
    }
    if let Some(g) = &rep.grasp_error {
        println!(
            "grasp error as the fingers closed (the twin's truth against the planned point, {} closes): mean |across| {:.2} cm, |along| {:.2} cm, |height| {:.2} cm",
            g.cycles, g.mean_abs_across_cm, g.mean_abs_along_cm, g.mean_abs_height_cm
        );
        if let Some([a, l, h]) = g.within_2sd {
            println!(
                "  the true tip within twice the estimator's sd of its estimate: across {:.0} %, along {:.0} %, height {:.0} % (honest: about 95 %)",
                a * 100.0,
                l * 100.0,
                h * 100.0
            );
        }
    }
    if let Some(n) = rep.marker_nis_per_dof {
        println!("  marker looks: mean NIS per degree of freedom {n:.2} (honest: about 1)");
    }
    if let Some(c) = rep.corrections {
        println!(
            "  corrective moves by the markers, mean a cycle: {:.2} above the part ({:.0} % none, {:.0} % at most one), {:.2} down at it",
            c.approach_mean,
            c.approach_none * 100.0,
            c.approach_at_most_one * 100.0,
            c.grasp_mean
        );
    }
    let names: Vec<String> = files.iter().map(|p| p.display().to_string()).collect();
    println!("wrote {}", names.join(", "));
    Ok(ExitCode::SUCCESS)
}

/// The dry run's progress on the terminal: the motor calibration (when
/// asked for), then the cycles. Hidden with --json and when stderr is not
/// a terminal.
struct DryRunBars {
    calibration: indicatif::ProgressBar,
    cycles: indicatif::ProgressBar,
}

impl DryRunBars {
    fn new(quiet: bool, calibrate: bool, cycles: usize) -> DryRunBars {
        use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
        let bar = |len: usize, template: &str| {
            let b = ProgressBar::with_draw_target(Some(len as u64), ProgressDrawTarget::stderr());
            if let Ok(style) = ProgressStyle::with_template(template) {
                b.set_style(style.progress_chars("=> "));
            }
            if quiet {
                b.set_draw_target(ProgressDrawTarget::hidden());
            }
            b
        };
        let calibration = bar(
            pickcell::arm::MOTORS,
            "calibrating motors [{bar:20}] {pos}/{len} {msg} ({elapsed})",
        );
        if calibrate {
            calibration.set_message("starting the twin");
            calibration.enable_steady_tick(std::time::Duration::from_millis(200));
        } else {
            calibration.finish_and_clear();
        }
        DryRunBars {
            calibration,
            cycles: bar(cycles, "cycle {pos}/{len} [{bar:30}] {msg} ({elapsed})"),
        }
    }

    fn calibrating(&self, index: usize, what: &str) {
        self.calibration.set_position(index as u64);
        self.calibration.set_message(what.to_string());
    }

    fn cycle(&self, k: usize, outcome: &str, successes: usize) {
        if !self.calibration.is_finished() {
            self.calibration.finish();
        }
        self.cycles.set_position(k as u64);
        self.cycles
            .set_message(format!("{outcome}, successes {successes}/{k}"));
    }

    fn finish(&self) {
        if !self.calibration.is_finished() {
            self.calibration.finish();
        }
        self.cycles.finish();
    }
}

/// The dry run as the console runs it: a cycle at a time, the twin's
/// operator only doing what the page asks of a person (Clear: the arm put
/// at home by hand).
pub struct ServedDryRun {
    cell: Option<pickcell::sim::dryrun::DryRunCell>,
    report_dir: PathBuf,
    cfg: CellConfig,
    /// the live picture's thread, and what ends it
    live: Option<(
        std::sync::Arc<std::sync::atomic::AtomicBool>,
        std::thread::JoinHandle<()>,
    )>,
}

/// Start a dry run for the console: the twin, the cell against it, the
/// e-stop on a second handle of the port, what the test reads of the twin
/// (the moment its device latched an e-stop), and `interrupt` wired to the
/// link (the console's Stop).
pub fn served_dry_run(
    a: &DryRunArgs,
    cfg: &CellConfig,
    interrupt: std::sync::Arc<std::sync::atomic::AtomicBool>,
    fps: f64,
) -> Result<(
    ServedDryRun,
    pickcell::console::server::EstopFn,
    pickcell::console::server::SimStatusFn,
)> {
    use pickcell::sim::dryrun::{DryRunCell, DryRunProgress};
    let (surface, motors) = checked_inputs(a, cfg)?;
    let opts = dry_run_options(a, cfg, surface, motors)?;
    let bars = DryRunBars::new(false, a.calibrate_motors, 0);
    // the cycles are shown on the page
    bars.cycles.finish_and_clear();
    let mut cell = DryRunCell::start(cfg, &opts, |p| {
        if let DryRunProgress::Calibrating { index, what } = p {
            bars.calibrating(index, what)
        }
    })?;
    bars.finish();
    cell.set_interrupt(interrupt);
    let port = cell
        .take_estop_port()
        .context("the twin's port: no second handle for the e-stop")?;
    let device = cell.sim_device();
    let sim: pickcell::console::server::SimStatusFn = std::sync::Arc::new(move || {
        let d = device.lock().unwrap_or_else(|p| p.into_inner());
        json!({
            "state": format!("{:?}", d.state()),
            "estop_unix_ms": d.last_estop_unix_ms(),
        })
    });
    let view = cell.another_view("live", super::serve::LIVE_SCALE)?;
    let live = super::serve::live_view(view, fps)?;
    Ok((
        ServedDryRun {
            cell: Some(cell),
            report_dir: a.report.clone(),
            cfg: cfg.clone(),
            live: Some(live),
        },
        super::serve::estop_on(port),
        sim,
    ))
}

impl ServedDryRun {
    fn cell(&self) -> Result<&pickcell::sim::dryrun::DryRunCell> {
        self.cell.as_ref().context("the dry run has ended")
    }
}

impl super::serve::ServedCell for ServedDryRun {
    fn state(&self) -> pickcell::cell::state::CellState {
        self.cell()
            .map_or(pickcell::cell::state::CellState::WaitHome, |c| {
                c.cycle().state()
            })
    }
    fn run_cycle(&mut self) -> Option<(pickcell::cell::cycle::CycleReport, serde_json::Value)> {
        let c = self.cell.as_mut()?;
        let row = serde_json::to_value(c.run_cycle()).unwrap_or_default();
        Some((c.last_report()?.clone(), row))
    }
    fn estopped(&mut self) {
        if let Some(c) = self.cell.as_mut() {
            c.cycle_mut().emergency_stop();
        }
    }
    fn clear(&mut self) -> Result<String> {
        let c = self.cell.as_mut().context("the dry run has ended")?;
        Ok(c.operator_clears())
    }
    fn select(&mut self, classes: Option<Vec<usize>>) {
        if let Some(c) = self.cell.as_mut() {
            c.cycle_mut().select_classes(classes);
        }
    }
    fn prefer(&mut self, at_cm: [f64; 2]) {
        if let Some(c) = self.cell.as_mut() {
            c.cycle_mut().prefer_next(Some(at_cm));
        }
    }
    fn map(&self) -> Option<&pickcell::vision::calibration::TableMap> {
        self.cell.as_ref().map(|c| &c.cycle().eyes().map)
    }
    fn counters(&self) -> serde_json::Value {
        let rows = self.cell.as_ref().map_or(&[][..], |c| c.rows());
        super::serve::counters_of(rows.iter().map(|r| (r.outcome, r.intervention.is_some())))
    }
    fn finish(&mut self) -> Result<Option<String>> {
        if let Some((stop, thread)) = self.live.take() {
            stop.store(true, std::sync::atomic::Ordering::SeqCst);
            let _ = thread.join();
        }
        let Some(c) = self.cell.take() else {
            return Ok(None);
        };
        let rep = c.finish();
        let files = pickcell::sim::dryrun::write_report(&self.cfg, &rep, &self.report_dir)?;
        Ok(Some(format!(
            "{} of {} cycles succeeded; the report is in {}",
            rep.successes,
            rep.cycles,
            files
                .first()
                .and_then(|f| f.parent())
                .unwrap_or(&self.report_dir)
                .display()
        )))
    }
}
