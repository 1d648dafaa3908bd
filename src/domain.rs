//! The cell's domain types: the arm's geometry, joint limits and motor
//! rates, the table frame, the workspace and the objects. The bottom layer
//! of pickcell (docs/architecture.md): it imports nothing of the crate;
//! `config` parses and validates into these types, and `arm`, `vision`,
//! `link` and `cell` take them from here.

use serde::{Deserialize, Serialize};

/// Index of a motor on the wire (PROTOCOL.md order).
pub const MOTOR_NAMES: [&str; 5] = ["base", "shoulder", "elbow", "wrist", "gripper"];

/// A closed range, in the units of the field it belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Range {
    pub min: f64,
    pub max: f64,
}

impl Range {
    pub fn contains(&self, v: f64) -> bool {
        v >= self.min && v <= self.max
    }
}

/// Arm geometry (cm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geometry {
    pub shoulder_height_cm: f64,
    pub shoulder_offset_cm: f64,
    pub upper_arm_cm: f64,
    pub forearm_cm: f64,
    pub gripper_cm: f64,
    pub gripper_max_open_cm: f64,
}

/// Joint limits: the four rotary joints in radians, the gripper opening in cm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct JointLimits {
    /// base, shoulder, elbow, wrist (radians)
    pub rotary_rad: [Range; 4],
    pub gripper_cm: Range,
}

/// Timing of one motor: rates in joint units per second (rad/s for the
/// rotary joints, cm/s for the gripper), by direction on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MotorRate {
    /// rate when the motor runs `+` (raise / counter-clockwise / open)
    pub up_per_s: f64,
    /// rate when the motor runs `-`
    pub down_per_s: f64,
    /// joint travel lost on a direction reversal (rad or cm)
    pub backlash: f64,
    /// time from power on to motion (ms)
    pub lag_ms: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MotorModelConfig {
    pub rates: [MotorRate; 5],
    pub start_lag_ms: f64,
    pub max_move_ms: u32,
    pub split_long_moves: bool,
}

/// Table frame -> arm base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TableToBase {
    pub base_x_cm: f64,
    pub base_y_cm: f64,
    /// table-frame direction of the arm's +x axis (radians, CCW from table +x)
    pub base_yaw_rad: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Keepout {
    pub name: String,
    pub x_cm: Range,
    pub y_cm: Range,
    pub z_cm: Range,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Workspace {
    pub x_cm: Range,
    pub y_cm: Range,
    pub keepout: Vec<Keepout>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GraspConfig {
    pub approach_height_cm: f64,
    pub grip_margin_cm: f64,
    /// open this much wider than the part at the approach (cm), within the opening
    pub open_extra_cm: f64,
    /// fingertip height above the table at the grasp (cm)
    pub grip_height_cm: f64,
    pub angle_tolerance_rad: f64,
    pub pitch_preferred_rad: f64,
    pub pitch_relax_rad: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectClass {
    pub name: String,
    pub length_cm: f64,
    pub width_cm: f64,
    pub height_cm: f64,
    pub grip_width_cm: f64,
    /// the class looks the same after this rotation (radians)
    pub symmetry_rad: f64,
    pub colour: [u8; 3],
}

/// Where along the finger (wrist 0, fingertip 1) the finger marker sits.
pub const FINGER_MARKER_AT: f64 = 0.8;

/// How far apart two colours (RGB) are in chromaticity: the sum over r, g,
/// b of the difference of each over its colour's sum (0 = the same hue and
/// saturation; black counts as far from everything).
pub fn chroma_distance(a: [u8; 3], b: [u8; 3]) -> f64 {
    let c = |x: [u8; 3]| {
        let [r, g, b] = x.map(f64::from);
        chroma(r, g, b)
    };
    match (c(a), c(b)) {
        (Some(p), Some(q)) => (0..3).map(|k| (p[k] - q[k]).abs()).sum(),
        _ => f64::INFINITY,
    }
}

/// Chromaticity (r, g, b over their sum); `None` for black.
pub fn chroma(r: f64, g: f64, b: f64) -> Option<[f64; 3]> {
    let s = r + g + b;
    (s > 0.0).then(|| [r / s, g / s, b / s])
}
