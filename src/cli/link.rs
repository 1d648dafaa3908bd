//! `sim-device`, `status`, `jog` and `reset`: the serial link at the
//! command line. `sim-device` serves the simulated arm on a pseudo-terminal;
//! `status`, `jog` and `reset` talk to any device, simulated or real, for an
//! operator checking the wiring or clearing a latched stop.

use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

use anyhow::{Context, Result, bail};
use clap::Args;

use pickcell::arm::MOTORS;
use pickcell::cell::drive::LinkDriver;
use pickcell::cell::gate::MotionGate;
use pickcell::config::{CellConfig, MOTOR_NAMES};
use pickcell::link::client::connect_serial;
use pickcell::link::protocol::DeviceState;

use super::load_config;
use super::operator;

#[derive(Args, Debug)]
pub struct StatusArgs {
    /// Serial port of the device (default: serial.port of the config)
    #[arg(long, value_name = "PATH")]
    port: Option<String>,
    /// Also switch the arm's LED on (1) or off (0)
    #[arg(long, value_name = "0|1")]
    led: Option<u8>,
}

type Link = pickcell::link::client::SerialLink;

fn connect(cfg: &CellConfig, port: Option<&str>) -> Result<Link> {
    let port = port.unwrap_or(&cfg.serial.port).to_string();
    Ok(connect_serial(&port, &cfg.serial)?)
}

/// HELLO and STATUS: what the device is and what it is doing.
pub fn status(a: StatusArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    let mut link = connect(&cfg, a.port.as_deref())?;
    let info = link.info().cloned().context("no HELLO answer")?;
    let st = link.status()?;
    println!("port:        {}", link.port_name());
    println!(
        "firmware:    {} (protocol {})",
        info.fw_version, info.protocol
    );
    println!("max move:    {} ms", info.max_ms);
    println!("watchdog:    {} ms", info.watchdog_ms);
    println!("state:       {}", st.state.name());
    let rem: Vec<String> = MOTOR_NAMES
        .iter()
        .zip(st.remaining_ms)
        .map(|(n, r)| format!("{n} {r}"))
        .collect();
    println!("remaining:   {} (ms)", rem.join(", "));
    if let Some(on) = a.led {
        if on > 1 {
            bail!("--led must be 0 or 1, got {on}");
        }
        link.led(on == 1)?;
        println!("led:         {}", if on == 1 { "on" } else { "off" });
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct JogArgs {
    /// Serial port of the device (default: serial.port of the config)
    #[arg(long, value_name = "PATH")]
    port: Option<String>,
    /// base, shoulder, elbow, wrist or gripper
    joint: String,
    /// How far: degrees (+ = raise / counter-clockwise), for the gripper cm
    /// (+ = open); turned into motor ms with the nominal motor model
    #[arg(allow_hyphen_values = true, required_unless_present = "ms")]
    amount: Option<f64>,
    /// Run the motor this many signed ms instead
    #[arg(long, allow_hyphen_values = true, conflicts_with = "amount")]
    ms: Option<i32>,
}

/// Run one motor for a while. Ctrl-C sends the e-stop byte at once.
pub fn jog(a: JogArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    let Some(motor) = MOTOR_NAMES.iter().position(|n| *n == a.joint) else {
        bail!(
            "unknown joint `{}`: use one of {}",
            a.joint,
            MOTOR_NAMES.join(", ")
        );
    };
    let ms = match (a.ms, a.amount) {
        (Some(0), _) => bail!("--ms must not be 0"),
        (Some(ms), _) => ms,
        (None, Some(amount)) => jog_ms(&cfg, motor, amount)?,
        (None, None) => bail!("give an amount or --ms"),
    };
    // the config's limit before the port is opened; the device's own
    // (HELLO's max_ms) before the MOVE is sent
    check_jog_ms(
        ms,
        cfg.motors.max_move_ms,
        "motors.max_move_ms of the config",
    )?;
    let port = a.port.clone().unwrap_or_else(|| cfg.serial.port.clone());
    let operator::Guarded { link, stopped } = operator::open_guarded(&cfg, &port)?;
    let max_ms = link.info().map(|i| i.max_ms).unwrap_or(0);
    check_jog_ms(ms, max_ms, "the device's max_ms")?;
    let mut cmd = [0i32; MOTORS];
    cmd[motor] = ms;
    println!("MOVE {cmd:?} on {}", link.port_name());
    // the one MOVE without a confirmed pose, and it too goes through the gate
    let mut driver = LinkDriver::new(link);
    let result = MotionGate::from_config(&cfg).jog(&mut driver, &cmd);
    // Ctrl-C during the move: the e-stop ended it, whatever DONE said
    if stopped.load(Ordering::SeqCst) {
        eprintln!(
            "pickcell: stopped by Ctrl-C: e-stop sent, motors off; clear it with `pickcell reset --port {port}`"
        );
        return Ok(ExitCode::from(130));
    }
    let ran = result?;
    println!("DONE OK: {} ran {} ms", a.joint, ran[motor]);
    Ok(ExitCode::SUCCESS)
}

/// Refuse a jog longer than `max_ms` (named by `what`) before it is sent.
fn check_jog_ms(ms: i32, max_ms: u32, what: &str) -> Result<()> {
    if ms.unsigned_abs() > max_ms {
        bail!("--ms {ms} is longer than {what} ({max_ms} ms): jog in smaller steps; nothing sent");
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct ResetArgs {
    /// Serial port of the device (default: serial.port of the config)
    #[arg(long, value_name = "PATH")]
    port: Option<String>,
}

/// Clear a latched ESTOP or FAULT (`RESET`); the motors stay off and the
/// arm's pose is unknown afterwards.
pub fn reset(a: ResetArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    let mut link = connect(&cfg, a.port.as_deref())?;
    let before = link.status()?;
    let fault = operator::fault_name(&link);
    let port = link.port_name().to_string();
    if before.state == DeviceState::Moving {
        bail!("{port}: the device is running a move; not resetting (stop it first)");
    }
    link.reset()?;
    let after = link.status()?;
    match before.state {
        DeviceState::Idle => println!(
            "{port}: the device was IDLE (nothing latched); RESET sent, it is {} now",
            after.state.name()
        ),
        s => {
            println!(
                "{port}: the device was {}{fault}; RESET cleared it and it is {} now, motors off",
                s.name(),
                after.state.name()
            );
            println!(
                "the arm's pose is now unknown: put it at its home pose before the next run (pick asks you to confirm it)"
            );
        }
    }
    if after.state != DeviceState::Idle {
        bail!(
            "{port}: the device is still {} after RESET",
            after.state.name()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Motor ms for a jog of `amount` (deg, or cm for the gripper) with the
/// nominal model: start lag + travel / rate.
fn jog_ms(cfg: &CellConfig, motor: usize, amount: f64) -> Result<i32> {
    if !amount.is_finite() || amount == 0.0 {
        bail!("the amount must be a non-zero number, got {amount}");
    }
    let r = &cfg.motors.rates[motor];
    let travel = if motor < 4 {
        amount.to_radians()
    } else {
        amount
    };
    let rate = if travel > 0.0 {
        r.up_per_s
    } else {
        r.down_per_s
    };
    let ms = r.lag_ms + travel.abs() / rate * 1000.0;
    let max = cfg.motors.max_move_ms as f64;
    if ms > max {
        bail!(
            "{} {amount} needs {ms:.0} ms, more than the {max} ms limit: jog in smaller steps",
            MOTOR_NAMES[motor]
        );
    }
    Ok(ms.round() as i32 * travel.signum() as i32)
}
