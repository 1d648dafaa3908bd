//! SIMULATOR ONLY: the probe that reads the twin's true pose over the link
//! with `SIM POSE`, for the repeatability test and motor calibration in
//! simulation (`--probe pose`). A real device answers `ERR 3 UNKNOWN`; a
//! build without the `sim` feature has neither this nor the client's `SIM`
//! verbs.

use std::io::{Read, Write};

use crate::arm::Joints;
use crate::cell::drive::{LinkDriver, SharedLink};
use crate::cell::measure::{JointProbe, ProbeError, TipProbe};
use crate::link::clock::Clock;

impl<T: Read + Write, C: Clock> LinkDriver<T, C> {
    /// A probe reading the twin's true pose over the same link.
    pub fn sim_probe(&self) -> SimPoseProbe<T, C> {
        SimPoseProbe {
            link: self.link.clone(),
        }
    }
}

/// SIMULATOR ONLY: the twin's true pose through `SIM POSE`. A real device
/// answers `ERR 3 UNKNOWN`; no real-hardware path constructs this.
pub struct SimPoseProbe<T: Read + Write, C: Clock> {
    link: SharedLink<T, C>,
}

impl<T: Read + Write, C: Clock> TipProbe for SimPoseProbe<T, C> {
    fn tip_cm(&mut self, _planned: &Joints) -> Result<[f64; 3], ProbeError> {
        let p = self
            .link
            .borrow_mut()
            .sim_pose()
            .map_err(ProbeError::SimPose)?;
        Ok(p.tip_um.map(|v| v as f64 / 10_000.0))
    }
}

impl<T: Read + Write, C: Clock> JointProbe for SimPoseProbe<T, C> {
    fn joint(&mut self, i: usize, _guess: &Joints) -> Result<f64, ProbeError> {
        let p = self
            .link
            .borrow_mut()
            .sim_pose()
            .map_err(ProbeError::SimPose)?;
        let d = p.joints_mdeg.map(|v| v as f64 / 1000.0);
        let j = Joints::from_deg(d[0], d[1], d[2], d[3], p.gripper_um as f64 / 10_000.0);
        j.to_array().get(i).copied().ok_or(ProbeError::NoMotor(i))
    }
}
