//! Fixtures shared by the integration tests (`mod common;` in each): the
//! twin and its simulated device behind an in-process port on a virtual
//! clock, and the driver over it, as the tests of the link, the
//! measurements and the faults all set them up.

#![allow(dead_code)]

use std::sync::{Arc, Mutex};

use pickcell::cell::drive::LinkDriver;
use pickcell::config::CellConfig;
use pickcell::link::client::{ArmLink, LinkOptions};
use pickcell::link::clock::{Clock, VirtualClock};
use pickcell::sim::arm::SimCell;
use pickcell::sim::device::{DeviceConfig, SimDevice, SimPort, new_cell};

/// The link to the twin's device over the in-process port.
pub type SimLink = ArmLink<SimPort<VirtualClock>, VirtualClock>;

/// The cell's driver over [`SimLink`].
pub type Driver = LinkDriver<SimPort<VirtualClock>, VirtualClock>;

/// The twin of seed `seed` and its device, motion `speed` times real time
/// on `clock`.
pub fn twin(
    cfg: &CellConfig,
    clock: &VirtualClock,
    seed: u64,
    speed: f64,
) -> (Arc<Mutex<SimCell>>, Arc<Mutex<SimDevice>>) {
    let cell = new_cell(cfg, seed);
    let dev = Arc::new(Mutex::new(SimDevice::new(
        cell.clone(),
        DeviceConfig::from_cell(cfg, speed),
        clock.now_ms(),
    )));
    (cell, dev)
}

/// A link to `dev` with the default options, before its HELLO.
pub fn link(dev: &Arc<Mutex<SimDevice>>, clock: &VirtualClock) -> SimLink {
    ArmLink::new(
        SimPort::new(dev.clone(), clock.clone()),
        clock.clone(),
        "sim",
        LinkOptions::default(),
    )
}

/// The twin of seed `seed` at speed 1 on a new virtual clock, and the
/// cell's driver to it, HELLO done.
pub fn driven_twin(
    cfg: &CellConfig,
    seed: u64,
) -> (Arc<Mutex<SimCell>>, Arc<Mutex<SimDevice>>, Driver) {
    let clock = VirtualClock::new();
    let (cell, dev) = twin(cfg, &clock, seed, 1.0);
    let mut l = link(&dev, &clock);
    l.hello().expect("HELLO to the simulated device");
    (cell, dev, LinkDriver::new(l))
}

/// A picture of the twin's table with `objects` parts and no arm, made by
/// `pickcell sim-camera scene --seed SEED` into `dir`: pictures standing in
/// for a real cell's camera.
pub fn scene_png(dir: &std::path::Path, seed: u64, objects: usize) -> std::path::PathBuf {
    let p = dir.join("scene.png");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["sim-camera", "scene", "--no-arm", "--seed"])
        .arg(seed.to_string())
        .arg("--objects")
        .arg(objects.to_string())
        .arg("--out")
        .arg(&p)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    p
}
