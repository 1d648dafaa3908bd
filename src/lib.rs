//! pickcell: the controller of a vision-guided pick-and-place cell with an
//! OWI Robotic Arm Edge. The library holds all the work; the `pickcell`
//! binary only parses arguments, wires parts together and maps errors to
//! messages and exit codes.
//!
//! Data flow of one pick (see README):
//! `FrameSource -> Localizer -> TableMap -> grasp planner -> IK -> MotorModel
//! -> ArmLink -> serial -> device`, orchestrated by the cell state machine.

pub mod arm;
pub mod cell;
pub mod config;
pub mod console;
pub mod domain;
pub mod link;
pub mod plot;
pub mod record;
#[cfg(feature = "sim")]
pub mod sim;
pub mod solve;
pub mod stats;
pub mod vision;
