//! What the commands that move a real arm ask of the operator and check
//! before the first MOVE: an explicit confirmation that the arm stands at
//! home (never the end of input), a device that is not latched in ESTOP or
//! FAULT, no simulator-only probe on a real device, and Ctrl-C wired to the
//! e-stop byte.

use std::io::{BufRead, IsTerminal, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};

use pickcell::config::CellConfig;
use pickcell::link::client::{ArmLink, LATCHED_FAULT, SerialLink, connect_tty};
use pickcell::link::clock::Clock;
use pickcell::link::transport::open_serial;

/// How the operator confirms that the arm stands at its home pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HomeConfirm {
    /// `--home-confirmed`: the first confirmation is given on the command line
    Given,
    /// asked on the terminal
    Ask,
}

impl HomeConfirm {
    /// Check, before anything is opened, that the confirmations this run
    /// needs can be given: `later` says whether the command will ask again
    /// after its first one (a flag can only confirm the first). A closed or
    /// non-terminal standard input cannot confirm anything.
    pub fn check(given: bool, later: bool) -> Result<HomeConfirm> {
        let c = if given {
            HomeConfirm::Given
        } else {
            HomeConfirm::Ask
        };
        if (c == HomeConfirm::Ask || later) && !std::io::stdin().is_terminal() {
            bail!(
                "standard input is not a terminal, so nobody can confirm that the arm stands at home{}: run it at a terminal{}; nothing moved",
                if later {
                    " between the phases of this run"
                } else {
                    ""
                },
                if later {
                    ""
                } else {
                    ", or put the arm at home and pass --home-confirmed"
                }
            );
        }
        Ok(c)
    }

    /// The first confirmation: taken from the flag, or asked.
    pub fn first(self) -> Result<()> {
        match self {
            HomeConfirm::Given => Ok(()),
            HomeConfirm::Ask => ask_home(),
        }
    }
}

/// Ask the operator at the terminal to put the arm at home. Only `y`,
/// `yes` or an empty line (Enter) confirm; the end of input or any other
/// answer is an error, before any motion.
pub fn ask_home() -> Result<()> {
    // on stderr, so that a --json output on stdout stays clean
    eprint!(
        "put the arm at its home pose, then press Enter or type y to confirm (anything else aborts): "
    );
    std::io::stderr().flush()?;
    let mut line = String::new();
    let n = std::io::stdin()
        .lock()
        .read_line(&mut line)
        .context("standard input: cannot read the operator's answer")?;
    parse_confirmation(n, &line)
}

/// Whether a line read from the terminal (`n` bytes; 0 = end of input)
/// confirms the home pose.
fn parse_confirmation(n: usize, line: &str) -> Result<()> {
    if n == 0 {
        bail!(
            "standard input ended without an answer: the home pose is not confirmed; nothing moved"
        );
    }
    match line.trim().to_ascii_lowercase().as_str() {
        "" | "y" | "yes" => Ok(()),
        other => bail!("the home pose was not confirmed (answer `{other}`); nothing moved"),
    }
}

/// ` (NAME)` of the latched fault when the link saw which one, else empty
/// (a fault found latched at HELLO has no name).
pub fn fault_name<T: std::io::Read + Write, C: Clock>(link: &ArmLink<T, C>) -> String {
    match link.fault() {
        Some(f) if f != LATCHED_FAULT => format!(" ({f})"),
        _ => String::new(),
    }
}

/// Refuse to run on a device latched in ESTOP or FAULT (as HELLO's STATUS
/// found it): an operator must look at the arm and clear it with
/// `pickcell reset` first.
pub fn refuse_latched<T: std::io::Read + Write, C: Clock>(link: &ArmLink<T, C>) -> Result<()> {
    let port = link.port_name();
    if link.estop_latched() {
        bail!(
            "{port}: the device is latched in emergency stop (its own e-stop, or an earlier run's): check the arm, then clear it with `pickcell reset --port {port}`; nothing moved"
        );
    }
    if link.fault().is_some() {
        bail!(
            "{port}: the device has a latched fault{}: check the arm and the wiring, then clear it with `pickcell reset --port {port}`; nothing moved",
            fault_name(link)
        );
    }
    Ok(())
}

/// A device opened for motion: the port opened once, Ctrl-C wired to the
/// e-stop byte, HELLO, and a latched device refused, all before any MOVE.
pub struct Guarded {
    pub link: SerialLink,
    /// set by Ctrl-C, which has sent the e-stop byte
    pub stopped: Arc<AtomicBool>,
}

/// Open `port` for motion (see [`Guarded`]).
pub fn open_guarded(cfg: &CellConfig, port: &str) -> Result<Guarded> {
    let tty = open_serial(port, cfg.serial.baud, 2)?;
    let stopped = estop_on_ctrl_c(&tty, port)?;
    let link = connect_tty(tty, port, &cfg.serial)?;
    refuse_latched(&link)?;
    Ok(Guarded { link, stopped })
}

/// Whether HELLO came from pickcell's simulated device, the only one that
/// answers the `SIM` verbs.
#[cfg(feature = "sim")]
pub fn is_simulator(info: &pickcell::link::client::DeviceInfo) -> bool {
    info.fw_version == pickcell::sim::device::SIM_FW_VERSION
}

/// Refuse a simulator-only probe (`SIM POSE`) on a real device, before the
/// first MOVE.
#[cfg(feature = "sim")]
pub fn refuse_sim_probe_on_real<T: std::io::Read + Write, C: Clock>(
    link: &ArmLink<T, C>,
    what: &str,
) -> Result<()> {
    let info = link.info().context("no HELLO answer")?;
    if !is_simulator(info) {
        bail!(
            "{}: {what} reads the simulator's true pose (SIM POSE), and this device is firmware {}, not the simulator: use --probe marker (or --sim); nothing moved",
            link.port_name(),
            info.fw_version
        );
    }
    Ok(())
}

/// Ctrl-C sends the e-stop byte at once, from the signal handler, on its
/// own handle of `tty`; the returned flag tells that it happened.
pub fn estop_on_ctrl_c(tty: &serialport::TTYPort, port: &str) -> Result<Arc<AtomicBool>> {
    let mut estop_port = tty
        .try_clone_native()
        .with_context(|| format!("{port}: cannot duplicate the port handle"))?;
    let stopped = Arc::new(AtomicBool::new(false));
    let flag = stopped.clone();
    ctrlc::set_handler(move || {
        let _ = estop_port.write_all(&[pickcell::link::protocol::ESTOP_BYTE]);
        let _ = estop_port.flush();
        flag.store(true, Ordering::SeqCst);
    })
    .context("installing the Ctrl-C handler")?;
    Ok(stopped)
}

#[cfg(test)]
mod tests {
    use super::parse_confirmation;

    #[test]
    fn only_an_explicit_answer_confirms_the_home_pose() {
        assert!(parse_confirmation(1, "\n").is_ok());
        assert!(parse_confirmation(2, "y\n").is_ok());
        assert!(parse_confirmation(4, "YES\n").is_ok());
        assert!(parse_confirmation(0, "").is_err(), "end of input");
        assert!(parse_confirmation(2, "n\n").is_err());
        assert!(parse_confirmation(6, "later\n").is_err());
    }
}
