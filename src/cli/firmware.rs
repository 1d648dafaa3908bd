//! `pickcell sim-device --firmware`: the real AVR firmware in the loop of a
//! dry run. Builds `firmware/` (ELF + simavr harness), runs the emulated
//! board with its UART on a pty (the `--link` path the config's
//! `serial.port` names), and lets the harness's pin log drive the Rust twin
//! (`SimArm`), so the host's serial code talks to the firmware itself while
//! the twin moves by what the firmware did on its motor pins.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;

use pickcell::config::MOTOR_NAMES;
use pickcell::sim::device::new_cell;
use pickcell::sim::firmware::{self, FirmwareSim, PinFollower};

use super::load_config;

/// Options of `sim-device` for the firmware in the loop.
#[derive(Args, Debug, Clone)]
pub struct FirmwareArgs {
    /// Serve the real AVR firmware in the simavr emulator instead of the
    /// Rust device model; its motor pins drive the simulated arm
    #[arg(long)]
    pub firmware: bool,
    /// The firmware's source folder (built with make)
    #[arg(long, value_name = "DIR", requires = "firmware")]
    pub firmware_dir: Option<PathBuf>,
    /// Keep the harness's pin log here (default: a temporary file, removed on exit)
    #[arg(long, value_name = "FILE", requires = "firmware")]
    pub pin_log: Option<PathBuf>,
}

fn default_firmware_dir() -> PathBuf {
    let here = PathBuf::from("firmware");
    if here.join("Makefile").is_file() {
        here
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware")
    }
}

/// Serve the emulated firmware until Ctrl-C.
pub fn sim_device(
    a: &FirmwareArgs,
    seed: u64,
    speed: f64,
    link: Option<&Path>,
    config: Option<&Path>,
) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    if speed != 1.0 {
        bail!("--speed {speed}: the emulated firmware runs in real time; leave --speed at 1");
    }
    let dir = a.firmware_dir.clone().unwrap_or_else(default_firmware_dir);
    let build = firmware::build(&dir).context("building the firmware and its simavr harness")?;
    if let Some(size) = &build.size_report {
        eprintln!("pickcell sim-device: {size}");
    }
    let log = a.pin_log.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("pickcell-pins-{}.log", std::process::id()))
    });
    if let Some(link) = link {
        match std::fs::symlink_metadata(link) {
            Ok(m) if !m.file_type().is_symlink() => bail!(
                "{}: exists and is not a symbolic link; not replacing it",
                link.display()
            ),
            _ => {}
        }
    }
    let mut sim = FirmwareSim::start(&build, &log, link, Duration::from_secs(10))
        .context("starting the firmware emulator")?;
    let cell = new_cell(&cfg, seed);
    let follower = PinFollower::spawn(&log, cell.clone(), Duration::from_millis(5));
    println!("{}", sim.pty().display());
    if let Some(link) = link {
        println!("{} -> {}", link.display(), sim.pty().display());
    }
    eprintln!(
        "pickcell sim-device: firmware {} in simavr, twin seed {seed}, pin log {}, serving until Ctrl-C",
        build.elf.display(),
        log.display()
    );
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let mut harness_died = false;
    while !stop.load(Ordering::SeqCst) {
        if !sim.is_running() {
            // A Ctrl-C may have reached both of us at once.
            std::thread::sleep(Duration::from_millis(100));
            harness_died = !stop.load(Ordering::SeqCst);
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let driver = follower.stop().context("following the pin log")?;
    drop(sim);
    let pin_log =
        firmware::PinLog::read(&log).with_context(|| format!("reading {}", log.display()))?;
    let runs = pin_log.runs().len();
    for e in &pin_log.entries {
        if let firmware::LogEntry::End { t_ns, wall_ns, .. } = e {
            eprintln!(
                "pickcell sim-device: emulated {:.3} s in {:.3} s of wall time",
                *t_ns as f64 / 1e9,
                *wall_ns as f64 / 1e9
            );
        }
    }
    let j = cell
        .lock()
        .map_err(|_| anyhow::anyhow!("the twin's lock was poisoned"))?
        .true_joints()
        .to_deg_array();
    eprintln!(
        "pickcell sim-device: {} pin-log entries, {runs} motor runs; twin now {}",
        driver.applied,
        MOTOR_NAMES
            .iter()
            .zip(j)
            .map(|(n, v)| format!("{n} {v:.2}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if a.pin_log.is_none() {
        let _ = std::fs::remove_file(&log);
    }
    if harness_died {
        bail!("the firmware harness exited on its own (see its messages above)");
    }
    Ok(ExitCode::SUCCESS)
}
