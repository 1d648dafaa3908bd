//! `ArmLink` as the cell's `ArmDriver`: the cycle runner drives any device
//! (simulated on a pty, or the real firmware) through this adapter, and the
//! link's errors become the cell's `DriveError`s.

use std::io::{Read, Write};

use super::client::{ArmLink, LinkError};
use super::clock::Clock;
use super::protocol::DoneReason;
use crate::arm::motion::MotorCommand;
use crate::cell::cycle::{ArmDriver, DriveError};

impl From<LinkError> for DriveError {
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

impl<T: Read + Write, C: Clock> ArmDriver for ArmLink<T, C> {
    fn run_move(&mut self, cmd: &MotorCommand) -> Result<MotorCommand, DriveError> {
        let out = self.move_and_wait(*cmd)?;
        match out.why {
            DoneReason::Ok => Ok(out.actual_ms),
            DoneReason::Watchdog => Err(DriveError::Watchdog {
                port: self.port_name().to_string(),
            }),
            DoneReason::Estop => Err(DriveError::EStop {
                port: self.port_name().to_string(),
            }),
            DoneReason::Stopped => Err(DriveError::Refused(format!(
                "move stopped after {:?} ms",
                out.actual_ms
            ))),
        }
    }

    fn motors_off(&mut self) -> Result<(), DriveError> {
        // STOP, or STOP and the e-stop byte written blind if the link failed
        Ok(ArmLink::motors_off(self)?)
    }

    fn estop(&mut self) -> Result<(), DriveError> {
        Ok(ArmLink::estop(self)?)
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
        let d: &mut dyn ArmDriver = &mut l;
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
