//! The cell's [`ArmDriver`] over the real link ([`ArmLink`]), and the
//! simulator-only probes (over the same link) that read the twin's true pose with `SIM POSE`
//! (used by the repeatability test and motor calibration in simulation;
//! never on a real-hardware path).

use std::cell::RefCell;
use std::io::{Read, Write};
use std::rc::Rc;

use super::cycle::{ArmDriver, DriveError};
use super::measure::{JointProbe, ProbeError, TipProbe};
use crate::arm::Joints;
use crate::arm::motion::MotorCommand;
use crate::link::client::{ArmLink, LinkError};
use crate::link::clock::Clock;
use crate::link::protocol::DoneReason;

impl From<LinkError> for DriveError {
    /// The link's errors as the cell sees them: the device's own refusals
    /// (an error reply, a value out of range, a fault other than the
    /// watchdog) are `Refused`; a link that stopped answering is `LinkFault`.
    fn from(e: LinkError) -> Self {
        match e {
            LinkError::DeviceReset { port } => DriveError::DeviceReset { port },
            LinkError::Estop { port } => DriveError::EStop { port },
            LinkError::Fault { port, name } if name.as_deref() == Some("WATCHDOG") => {
                DriveError::Watchdog { port }
            }
            e @ (LinkError::DeviceError { .. }
            | LinkError::Range { .. }
            | LinkError::Fault { .. }) => DriveError::Refused(e.to_string()),
            e => DriveError::LinkFault(e.to_string()),
        }
    }
}

/// A link shared by the driver and a probe.
pub type SharedLink<T, C> = Rc<RefCell<ArmLink<T, C>>>;

/// Runs MOVEs over an [`ArmLink`] whose HELLO has been done.
pub struct LinkDriver<T: Read + Write, C: Clock> {
    pub link: SharedLink<T, C>,
}

impl<T: Read + Write, C: Clock> LinkDriver<T, C> {
    pub fn new(link: ArmLink<T, C>) -> Self {
        LinkDriver {
            link: Rc::new(RefCell::new(link)),
        }
    }

    /// SIMULATOR ONLY: a probe reading the twin's true pose over the same link.
    pub fn sim_probe(&self) -> SimPoseProbe<T, C> {
        SimPoseProbe {
            link: self.link.clone(),
        }
    }
}

impl<T: Read + Write, C: Clock> ArmDriver for LinkDriver<T, C> {
    fn run_move(&mut self, cmd: &MotorCommand) -> Result<MotorCommand, DriveError> {
        let mut link = self.link.borrow_mut();
        let out = link.move_and_wait(*cmd).map_err(DriveError::from)?;
        let port = || link.port_name().to_string();
        match out.why {
            DoneReason::Ok => Ok(out.actual_ms),
            DoneReason::Stopped => Err(DriveError::Stopped),
            DoneReason::Watchdog => Err(DriveError::Watchdog { port: port() }),
            DoneReason::Estop => Err(DriveError::EStop { port: port() }),
        }
    }
    fn motors_off(&mut self) -> Result<(), DriveError> {
        // STOP, or STOP and the e-stop byte written blind if the link failed
        self.link
            .borrow_mut()
            .motors_off()
            .map_err(DriveError::from)
    }
    fn estop(&mut self) -> Result<(), DriveError> {
        self.link.borrow_mut().estop().map_err(DriveError::from)
    }
}

fn probe_err(e: LinkError) -> ProbeError {
    ProbeError(format!("SIM POSE: {e}"))
}

/// SIMULATOR ONLY: the twin's true pose through `SIM POSE`. A real device
/// answers `ERR 3 UNKNOWN`; no real-hardware path constructs this.
pub struct SimPoseProbe<T: Read + Write, C: Clock> {
    link: SharedLink<T, C>,
}

impl<T: Read + Write, C: Clock> TipProbe for SimPoseProbe<T, C> {
    fn tip_cm(&mut self, _planned: &Joints) -> Result<[f64; 3], ProbeError> {
        let p = self.link.borrow_mut().sim_pose().map_err(probe_err)?;
        Ok(p.tip_um.map(|v| v as f64 / 10_000.0))
    }
}

impl<T: Read + Write, C: Clock> JointProbe for SimPoseProbe<T, C> {
    fn joint(&mut self, i: usize, _guess: &Joints) -> Result<f64, ProbeError> {
        let p = self.link.borrow_mut().sim_pose().map_err(probe_err)?;
        let d = p.joints_mdeg.map(|v| v as f64 / 1000.0);
        let j = Joints::from_deg(d[0], d[1], d[2], d[3], p.gripper_um as f64 / 10_000.0);
        j.to_array()
            .get(i)
            .copied()
            .ok_or_else(|| ProbeError(format!("there is no motor {i}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::CellConfig;
    use crate::link::client::LinkOptions;
    use crate::link::clock::VirtualClock;
    use crate::sim::device::{DeviceConfig, SimDevice, SimPort, new_cell};
    use std::sync::{Arc, Mutex};

    #[test]
    fn the_link_drives_moves_for_the_cell_and_maps_errors() {
        let c = CellConfig::default_cell().unwrap();
        let clock = VirtualClock::new();
        let dev = Arc::new(Mutex::new(SimDevice::new(
            new_cell(&c, 1),
            DeviceConfig::from_cell(&c, 1.0),
            0,
        )));
        let mut l = ArmLink::new(
            SimPort::new(dev.clone(), clock.clone()),
            clock.clone(),
            "sim",
            LinkOptions::default(),
        );
        l.hello().unwrap();
        let mut driver = LinkDriver::new(l);
        let d: &mut dyn ArmDriver = &mut driver;
        assert_eq!(
            d.run_move(&[100, 0, 0, -50, 0]).unwrap(),
            [100, 0, 0, -50, 0]
        );
        d.estop().unwrap();
        assert!(matches!(
            d.run_move(&[10, 0, 0, 0, 0]),
            Err(DriveError::EStop { .. })
        ));
        d.motors_off().unwrap();
        dev.lock().unwrap().reboot(clock.now_ms());
        assert!(matches!(
            d.run_move(&[10, 0, 0, 0, 0]),
            Err(DriveError::DeviceReset { .. })
        ));
    }
}
