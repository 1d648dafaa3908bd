//! The OWI Robotic Arm Edge model: joint values, frames, kinematics, grasp
//! planning and the motor timing model. Everything here is pure: no I/O, no
//! clock, so it is tested with plain values.
//!
//! Conventions (also in `config/cell.toml` and the README):
//! - base: 0 = straight ahead (arm +x), + = counter-clockwise seen from above;
//! - shoulder: 0 = upper arm horizontal forward, + = raise;
//! - elbow: relative to the upper arm, 0 = in line, + = raise the forearm;
//! - wrist: relative to the forearm, 0 = in line, + = raise the gripper;
//! - pitch of the gripper (tip direction) = shoulder + elbow + wrist,
//!   straight down = -90 deg;
//! - gripper: opening in cm, + on the wire opens.
//!
//! The `+` direction of every joint is the protocol's `+` motor direction.

pub mod estimate;
pub mod grasp;
pub mod kinematics;
pub mod motion;
pub mod path;

use serde::{Deserialize, Serialize};

pub use kinematics::{ArmModel, IkError, IkSolution, TipPose};

/// Number of motors (and wire fields of a MOVE).
pub const MOTORS: usize = 5;

/// Joint values of the arm: four rotary joints in radians and the gripper
/// opening in cm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Joints {
    pub base_rad: f64,
    pub shoulder_rad: f64,
    pub elbow_rad: f64,
    pub wrist_rad: f64,
    pub gripper_cm: f64,
}

impl Joints {
    /// Values in motor order (base, shoulder, elbow, wrist: rad; gripper: cm).
    pub fn to_array(&self) -> [f64; MOTORS] {
        [
            self.base_rad,
            self.shoulder_rad,
            self.elbow_rad,
            self.wrist_rad,
            self.gripper_cm,
        ]
    }

    pub fn from_array(a: [f64; MOTORS]) -> Self {
        Joints {
            base_rad: a[0],
            shoulder_rad: a[1],
            elbow_rad: a[2],
            wrist_rad: a[3],
            gripper_cm: a[4],
        }
    }

    /// Build from degrees (rotary joints) and cm (gripper), as at the CLI edge.
    pub fn from_deg(base: f64, shoulder: f64, elbow: f64, wrist: f64, gripper_cm: f64) -> Self {
        Joints {
            base_rad: base.to_radians(),
            shoulder_rad: shoulder.to_radians(),
            elbow_rad: elbow.to_radians(),
            wrist_rad: wrist.to_radians(),
            gripper_cm,
        }
    }

    /// Rotary joints in degrees, gripper in cm (for display).
    pub fn to_deg_array(&self) -> [f64; MOTORS] {
        [
            self.base_rad.to_degrees(),
            self.shoulder_rad.to_degrees(),
            self.elbow_rad.to_degrees(),
            self.wrist_rad.to_degrees(),
            self.gripper_cm,
        ]
    }

    /// Approach pitch of the gripper (rad), straight down = -pi/2.
    pub fn pitch_rad(&self) -> f64 {
        self.shoulder_rad + self.elbow_rad + self.wrist_rad
    }
}
