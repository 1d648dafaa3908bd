//! The cell's ports: what the executor needs of the camera and the arm, as
//! two small traits with typed errors ([`Eyes`], [`ArmDriver`]), and the
//! values that cross them. The real camera and device, the simulated ones
//! and the tests' fakes all stand behind these. Nothing here imports the
//! executor.

use serde::Serialize;

use super::gate::token::GateToken;
use crate::arm::estimate::Ray;
use crate::arm::motion::MotorCommand;
use crate::link::client::LinkError;
use crate::vision::VisionError;

/// An object seen on the table, already mapped to table cm.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sighting {
    /// index into the config's classes
    pub class: usize,
    /// centre (table frame, cm)
    pub x_cm: f64,
    pub y_cm: f64,
    /// long axis direction (table frame, rad)
    pub angle_rad: f64,
    /// centre in the image (px), for reports
    pub center_px: [f64; 2],
    pub score: f64,
}

/// What one look at the table found, and how long each part took (ms).
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Look {
    pub sightings: Vec<Sighting>,
    pub capture_ms: f64,
    /// descriptor / network time of the localizer
    pub descriptors_ms: f64,
    /// matching / decoding time of the localizer
    pub matching_ms: f64,
}

/// The balls on the arm as one picture showed them: the camera's ray
/// through each one's seen centre (table frame), `None` where it was not
/// seen.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MarkerLook {
    /// the gripper marker
    pub gripper: Option<Ray>,
    /// the finger marker, where the cell has one
    pub finger: Option<Ray>,
}

/// Capture, localize and map to table cm.
pub trait Eyes {
    fn look(&mut self) -> Result<Look, EyesError>;
    /// Take one picture and look in it for the gripper marker near where
    /// the estimate puts it (`gripper_cm`, table frame) and for the finger
    /// marker near `finger_cm` (`None`: the cell has none). Eyes that cannot
    /// see a marker (no camera model, test fakes) keep this default, and
    /// the cycle then runs open loop.
    fn find_markers(
        &mut self,
        gripper_cm: [f64; 3],
        finger_cm: Option<[f64; 3]>,
    ) -> Result<MarkerLook, EyesError> {
        let _ = (gripper_cm, finger_cm);
        Ok(MarkerLook::default())
    }
    /// The camera's optical centre in the table frame (cm), from which the
    /// cell casts the arm's silhouette to leave out what the arm may hide
    /// ([`crate::cell::arm_view`]). Eyes with no calibrated camera keep
    /// this default (`None`), and the cell then looks for parts only with
    /// the arm at home, out of the picture.
    fn camera_centre_cm(&self) -> Option<[f64; 3]> {
        None
    }
}

/// Why a look gave nothing to go on. The vision errors are kept as they are
/// (not as text), so a caller can tell a camera that is gone from a
/// picture the localizer could not use.
#[derive(Debug, thiserror::Error)]
pub enum EyesError {
    /// The camera gave no picture, or one that cannot be read.
    #[error("camera: {0}")]
    Camera(VisionError),
    /// The frame source has run out (pictures from files, a closed stream).
    #[error("camera: the frame source has no more frames")]
    NoFrame,
    /// The localizer failed on the picture.
    #[error("localizer: {0}")]
    Localizer(VisionError),
    /// These eyes look for the arm's markers only, not for parts.
    #[error("localizer: this camera looks only for the arm's markers")]
    MarkersOnly,
}

impl EyesError {
    /// Whether the camera, not the localizer, failed.
    pub fn is_camera(&self) -> bool {
        matches!(self, EyesError::Camera(_) | EyesError::NoFrame)
    }
}

/// Why a MOVE did not run to completion.
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    /// The link failed (retries exhausted, the port gone): the link's own error.
    #[error("link fault: {0}")]
    LinkFault(LinkError),
    #[error("{port}: the device reset (BOOT): the arm's position is no longer known")]
    DeviceReset { port: String },
    #[error("{port}: the device's watchdog stopped the move")]
    Watchdog { port: String },
    #[error("{port}: emergency stop")]
    EStop { port: String },
    /// The device answered the MOVE with an error, a range or a fault.
    #[error("the device refused the move: {0}")]
    Refused(LinkError),
    #[error("the move was stopped before it ended")]
    Stopped,
}

/// One MOVE at a time on the device.
pub trait ArmDriver {
    /// Run one MOVE and wait for its DONE; returns the ms each motor actually
    /// ran. Any stop other than a normal end is an error. Only the motion
    /// gate ([`crate::cell::gate::MotionGate`]) can issue the pass, so every
    /// MOVE of the cell has been checked there.
    fn run_move(&mut self, cmd: &MotorCommand, pass: GateToken)
    -> Result<MotorCommand, DriveError>;
    /// All motors off now (best effort).
    fn motors_off(&mut self) -> Result<(), DriveError>;
    /// Send the emergency-stop byte (best effort).
    fn estop(&mut self) -> Result<(), DriveError>;
}
