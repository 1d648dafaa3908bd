//! Command bodies of the `pickcell` binary, one module per area.
//! Each returns `anyhow::Result<ExitCode>`; `main` prints errors.

pub mod arm;
pub mod cell;
#[cfg(feature = "sim")]
pub mod dryrun;
#[cfg(feature = "sim")]
pub mod firmware;
pub mod link;
pub mod num;
pub mod operator;
pub mod replay;
pub mod serve;
#[cfg(feature = "sim")]
pub mod simcamera;
#[cfg(feature = "sim")]
pub mod simdevice;
pub mod unet;
pub mod vision;

use std::path::Path;

use anyhow::{Context, Result};
use pickcell::config::CellConfig;

/// Run `run` with the flight recorder on when `--record` names a file
/// (created before anything moves). The recording is finished whatever
/// `run` returns, and one line on stderr says what it holds; a run that
/// fails before anything was recorded leaves no file.
pub fn recorded<T>(path: Option<&Path>, run: impl FnOnce() -> Result<T>) -> Result<T> {
    let Some(p) = path else { return run() };
    pickcell::record::start(p)?;
    let out = run();
    let finished = pickcell::record::finish();
    let out = match (out, finished) {
        (Ok(v), Ok(summary)) => {
            if let Some(s) = summary {
                let n = |t: pickcell::record::Topic| s.messages.get(t.name()).copied().unwrap_or(0);
                use pickcell::record::Topic;
                eprintln!(
                    "recorded {} frames, {} motor commands, {} protocol lines and {} cycles to {} ({:.1} MB)",
                    n(Topic::Camera),
                    n(Topic::MotorCommand),
                    n(Topic::LinkOut) + n(Topic::LinkIn),
                    n(Topic::Cycle),
                    s.path.display(),
                    s.bytes as f64 / 1e6
                );
            }
            v
        }
        (Ok(_), Err(e)) => return Err(e.into()),
        (Err(e), finished) => {
            match finished {
                // failed before anything happened (a bad port, a camera that
                // did not open): no recording is left behind
                Ok(Some(s)) if s.messages.values().all(|&n| n == 0) => {
                    let _ = std::fs::remove_file(&s.path);
                }
                Ok(_) => {}
                Err(f) => eprintln!("pickcell: {f}"),
            }
            return Err(e);
        }
    };
    Ok(out)
}

/// Load the cell config named by `--config`, or the embedded default.
pub fn load_config(path: Option<&Path>) -> Result<CellConfig> {
    Ok(match path {
        Some(p) => CellConfig::load(p)?,
        None => CellConfig::default_cell()?,
    })
}

#[cfg(feature = "sim")]
/// The fastest the simulated device may run motion against wall time. The
/// twin's physics and the cycle's arm time do not depend on the speed (equal
/// results from 1 to 10^6, docs/faults.md "Simulation speed"), but no run is
/// faster above about 20 (the host's work bounds it), and the device thread
/// wakes every 2 ms of wall time, so a STOP or an e-stop lands up to
/// 2 ms x speed later in motion time: 0.2 s at 100.
pub const MAX_SIM_SPEED: f64 = 100.0;

#[cfg(feature = "sim")]
/// Refuse a simulation speed (`flag`) that is not a number in (0, MAX_SIM_SPEED].
pub fn check_sim_speed(speed: f64, flag: &str) -> Result<()> {
    if !(speed.is_finite() && speed > 0.0) {
        anyhow::bail!("{flag} must be a positive number, got {speed}");
    }
    if speed > MAX_SIM_SPEED {
        anyhow::bail!(
            "{flag} {speed} is more than the simulation allows (at most {MAX_SIM_SPEED}): above it a STOP lands too late in motion time, and no run is faster"
        );
    }
    Ok(())
}

/// Make sure `dir` is a folder that can be written, before the work whose
/// results go there: creates it, writes and removes a probe file.
pub fn check_writable_dir(dir: &Path, flag: &str) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{flag} {}: cannot create the folder", dir.display()))?;
    let probe = dir.join(".pickcell-write-check");
    std::fs::write(&probe, b"")
        .with_context(|| format!("{flag} {}: cannot write in the folder", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}
