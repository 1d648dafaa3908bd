//! The cell's [`ArmDriver`] over the real link ([`ArmLink`]): the one
//! adapter from the link to the cell. The simulator's probe that reads the
//! twin's true pose over the same link (`SIM POSE`) is in `sim::probe`, so
//! a build without the simulator has none.

use std::cell::RefCell;
use std::io::{Read, Write};
use std::rc::Rc;

use super::gate::token::GateToken;
use super::ports::{ArmDriver, DriveError};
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
            // the operator's Stop: no move started, or the running one ended
            LinkError::Interrupted { .. } => DriveError::Stopped,
            LinkError::Fault { port, name } if name.as_deref() == Some("WATCHDOG") => {
                DriveError::Watchdog { port }
            }
            e @ (LinkError::DeviceError { .. }
            | LinkError::Range { .. }
            | LinkError::Fault { .. }) => DriveError::Refused(e),
            e => DriveError::LinkFault(e),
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
}

impl<T: Read + Write, C: Clock> ArmDriver for LinkDriver<T, C> {
    fn run_move(&mut self, cmd: &MotorCommand, _: GateToken) -> Result<MotorCommand, DriveError> {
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

#[cfg(all(test, feature = "sim"))]
mod tests {
    use super::*;
    use crate::arm::motion::{JointState, MotorModel};
    use crate::cell::gate::{GateError, MotionGate};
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
        // every MOVE goes through the gate, from the pose the arm is put in
        let gate = MotionGate::from_config(&c);
        let motors = MotorModel::new(c.motors, c.limits);
        let home = JointState::at(c.home);
        let run = |d: &mut dyn ArmDriver, cmd| gate.run(d, Some(&home), &motors, cmd);
        assert_eq!(run(d, &[-100, 0, 0, -50, 0]).unwrap(), [-100, 0, 0, -50, 0]);
        d.estop().unwrap();
        assert!(matches!(
            run(d, &[-10, 0, 0, 0, 0]),
            Err(GateError::Drive(DriveError::EStop { .. }))
        ));
        d.motors_off().unwrap();
        dev.lock().unwrap().reboot(clock.now_ms());
        assert!(matches!(
            run(d, &[-10, 0, 0, 0, 0]),
            Err(GateError::Drive(DriveError::DeviceReset { .. }))
        ));
    }
}
