//! `sim-device`: the simulated arm on a pseudo-terminal (and its camera
//! over HTTP), for a `pick` in another process to drive (with the `sim`
//! feature only).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use clap::Args;

use pickcell::link::clock::{Clock, SystemClock};

use super::load_config;
use pickcell::sim::device::spawn_pty;

#[derive(Args, Debug)]
pub struct SimDeviceArgs {
    /// Seed of the twin's true parameters and of the objects on its table
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Motion runs this many times faster than real time (watchdog and
    /// protocol timeouts stay in wall time; at most 100)
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true, value_parser = super::num::sim_speed)]
    speed: f64,
    /// Make PATH a symbolic link to the pty (replacing an old link there)
    #[arg(long, value_name = "PATH")]
    link: Option<PathBuf>,
    /// Also serve the simulated camera over HTTP on ADDR (for example
    /// 127.0.0.1:8090), as a cell's IP camera: `pick --camera
    /// http://ADDR/frame.jpg` looks at the twin from another process
    /// (/stream.mjpg to watch). The twin's operator then empties the place
    /// spot after the cell's picture of each new part there, and lays new
    /// parts (those of the config's localizer) when none is left or the
    /// cell looked three times without moving the arm from home
    #[arg(long, value_name = "ADDR")]
    camera_stream: Option<String>,
    #[command(flatten)]
    firmware: super::firmware::FirmwareArgs,
}

/// Serve the simulated device until Ctrl-C.
pub fn sim_device(a: SimDeviceArgs, config: Option<&Path>) -> Result<ExitCode> {
    if a.firmware.firmware {
        if a.camera_stream.is_some() {
            bail!(
                "--camera-stream serves the simulated device's camera; with --firmware it is not built yet: leave one of them out"
            );
        }
        return super::firmware::sim_device(
            &a.firmware,
            a.seed,
            a.speed,
            a.link.as_deref(),
            config,
        );
    }
    let cfg = load_config(config)?;
    let handle = spawn_pty(&cfg, a.seed, a.speed).context("starting the simulated device")?;
    // the camera first: an address that cannot be served leaves no link
    let camera_server = match &a.camera_stream {
        Some(addr) => {
            // the parts the config's localizer is made for, laid as the
            // dry run's operator lays them
            let classes = pickcell::sim::dryrun::paper_classes(&cfg, cfg.localizer.kind);
            let layout = pickcell::sim::dryrun::operator_layout(&cfg, 4, &classes, true);
            let camera = pickcell::sim::camera::SimCamera::for_cell(&cfg, 1)?;
            Some(pickcell::sim::stream::serve_camera(
                addr,
                &cfg,
                camera,
                handle.cell.clone(),
                layout,
                pickcell::sim::dryrun::operator_rng(a.seed),
                a.seed,
            )?)
        }
        None => None,
    };
    if let Some(link) = &a.link {
        match std::fs::symlink_metadata(link) {
            Ok(m) if m.file_type().is_symlink() => std::fs::remove_file(link)
                .with_context(|| format!("{}: cannot remove the old link", link.display()))?,
            Ok(_) => bail!(
                "{}: exists and is not a symbolic link; not replacing it",
                link.display()
            ),
            Err(_) => {}
        }
        std::os::unix::fs::symlink(&handle.path, link)
            .with_context(|| format!("{}: cannot create the link", link.display()))?;
    }
    println!("{}", handle.path.display());
    if let Some(link) = &a.link {
        println!("{} -> {}", link.display(), handle.path.display());
    }
    if let Some(c) = &camera_server {
        println!("http://{}/frame.jpg", c.addr);
    }
    eprintln!(
        "pickcell sim-device: seed {}, speed {}x, serving until Ctrl-C",
        a.seed, a.speed
    );
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the Ctrl-C handler")?;
    }
    let clock = SystemClock::new();
    while !stop.load(Ordering::SeqCst) {
        clock.sleep_ms(20);
    }
    let counters = handle
        .device
        .lock()
        .map(|d| d.counters())
        .unwrap_or_default();
    handle.stop();
    if let Some(link) = &a.link {
        let _ = std::fs::remove_file(link);
    }
    eprintln!(
        "pickcell sim-device: stopped after {} moves ({} retransmissions, {} NAKs)",
        counters.moves, counters.retransmissions, counters.naks
    );
    Ok(ExitCode::SUCCESS)
}
