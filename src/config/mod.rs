//! The cell configuration, in two stages.
//!
//! Stage one (`raw`) mirrors `config/cell.toml` with serde and rejects unknown
//! keys; stage two (`CellConfig`) holds checked values in the units the rest of
//! pickcell uses (radians inside, cm, ms). Every failure is a [`ConfigError`]
//! that names the file, the key and the reason, so an integrator editing a
//! cell file gets one line that says what to fix.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub mod motors;

pub use crate::domain::{
    FINGER_MARKER_AT, Geometry, GraspConfig, JointLimits, Keepout, MOTOR_NAMES, MotorModelConfig,
    MotorRate, ObjectClass, Range, TableToBase, Workspace,
};

/// A configuration problem, always tied to a file and (where there is one) a key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {reason}")]
    Read { file: PathBuf, reason: String },
    #[error("{file}:{line}: TOML syntax: {reason}")]
    Syntax {
        file: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("{file}: key `{key}`: {reason}")]
    Key {
        file: PathBuf,
        key: String,
        reason: String,
    },
    #[error("{file}: key `{key}`: {reason}")]
    Invalid {
        file: PathBuf,
        key: String,
        reason: String,
    },
    #[error("{file}: cannot write: {reason}")]
    Write { file: PathBuf, reason: String },
}

impl ConfigError {
    /// The key the error is about, if any.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Key { key, .. } | ConfigError::Invalid { key, .. } => Some(key),
            _ => None,
        }
    }
}

/// Raw TOML structures (stage one). Field names are the file's keys.
pub mod raw {
    use serde::{Deserialize, Serialize};

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Cell {
        pub arm: Arm,
        pub joints: Joints,
        pub motors: Motors,
        pub table: Table,
        pub workspace: Workspace,
        pub home: Home,
        pub grasp: Grasp,
        pub place: Place,
        pub cell: Cycle,
        pub classes: Vec<Class>,
        pub serial: Serial,
        pub camera: Camera,
        pub marker: Marker,
        pub localizer: Localizer,
    }

    /// `[arm]`: the geometry's fields as written (checked by `validate`)
    pub type Arm = crate::domain::Geometry;

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Joints {
        pub base_deg: [f64; 2],
        pub shoulder_deg: [f64; 2],
        pub elbow_deg: [f64; 2],
        pub wrist_deg: [f64; 2],
        pub gripper_cm: [f64; 2],
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Motors {
        pub start_lag_ms: f64,
        pub max_move_ms: u32,
        pub split_long_moves: bool,
        pub base: JointMotor,
        pub shoulder: JointMotor,
        pub elbow: JointMotor,
        pub wrist: JointMotor,
        pub gripper: GripperMotor,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct JointMotor {
        pub up_deg_s: f64,
        pub down_deg_s: f64,
        pub backlash_deg: f64,
        /// this motor's start lag; `motors.start_lag_ms` when absent
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pub lag_ms: Option<f64>,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct GripperMotor {
        pub open_cm_s: f64,
        pub close_cm_s: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pub lag_ms: Option<f64>,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Table {
        pub base_x_cm: f64,
        pub base_y_cm: f64,
        pub base_yaw_deg: f64,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Workspace {
        pub x_cm: [f64; 2],
        pub y_cm: [f64; 2],
        #[serde(default)]
        pub keepout: Vec<Keepout>,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Keepout {
        pub name: String,
        pub x_cm: [f64; 2],
        pub y_cm: [f64; 2],
        pub z_cm: [f64; 2],
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Home {
        pub base_deg: f64,
        pub shoulder_deg: f64,
        pub elbow_deg: f64,
        pub wrist_deg: f64,
        pub gripper_cm: f64,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Grasp {
        pub approach_height_cm: f64,
        pub grip_margin_cm: f64,
        pub open_extra_cm: f64,
        pub grip_height_cm: f64,
        pub angle_tolerance_deg: f64,
        pub pitch_preferred_deg: f64,
        pub pitch_relax_deg: f64,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Place {
        pub x_cm: f64,
        pub y_cm: f64,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Cycle {
        pub policy: String,
        pub place_zone_cm: f64,
        pub pick_confirm_cm: f64,
        pub place_confirm_cm: f64,
        #[serde(default)]
        pub base_same_side_deg: f64,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Class {
        pub name: String,
        pub length_cm: f64,
        pub width_cm: f64,
        pub height_cm: f64,
        pub grip_width_cm: f64,
        pub symmetry_deg: f64,
        pub colour: [u8; 3],
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Serial {
        pub port: String,
        pub baud: u32,
        pub response_timeout_ms: u64,
        pub retries: u32,
        pub done_timeout_margin_ms: u64,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Camera {
        pub source: String,
        pub width_px: u32,
        pub height_px: u32,
        pub calibration: String,
        pub table_calibration: String,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Marker {
        pub colour: [u8; 3],
        pub radius_cm: f64,
        pub offset_cm: f64,
        pub search_px: f64,
        pub servo_steps: u32,
        pub servo_tolerance_cm: f64,
        #[serde(default)]
        pub finger_colour: Option<[u8; 3]>,
        #[serde(default)]
        pub finger_radius_cm: Option<f64>,
    }

    #[derive(Debug, Clone, Deserialize, Serialize)]
    #[serde(deny_unknown_fields)]
    pub struct Localizer {
        pub kind: String,
        pub sift_ratio: f64,
        pub sift_min_inliers: u32,
        pub sift_models: String,
        pub unet_model: String,
        pub unet_threads: u32,
        pub onnxruntime: String,
        #[serde(default)]
        pub unet_refine: bool,
        #[serde(default)]
        pub refine_erode_px: Option<u32>,
        #[serde(default)]
        pub refine_reject_below: Option<f64>,
        #[serde(default)]
        pub refine_from_end: bool,
        #[serde(default)]
        pub refine_max_shift_px: Option<f64>,
        #[serde(default)]
        pub refine_max_turn_deg: Option<f64>,
        #[serde(default)]
        pub lone_circles: Option<f64>,
    }
}

/// Which object a cycle picks next.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PickPolicy {
    /// nearest to the arm base first
    Nearest,
    /// classes in config order, nearest first within a class
    Class,
    /// in the order the localizer reported them
    Order,
    /// nearest in motor time: the part whose approach the motors reach
    /// soonest from where the arm is (all motors at once, their rates and
    /// lags)
    Quickest,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleConfig {
    pub policy: PickPolicy,
    pub place_zone_cm: f64,
    pub pick_confirm_cm: f64,
    pub place_confirm_cm: f64,
    /// the base comes to each approach (over the part, over the place
    /// spot) turning counter-clockwise: where it would arrive turning the
    /// other way it first goes this far past and comes back (deg; 0: off),
    /// so the gear play is taken up on the same side every time
    pub base_same_side_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SerialConfig {
    pub port: String,
    pub baud: u32,
    pub response_timeout_ms: u64,
    pub retries: u32,
    pub done_timeout_margin_ms: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum CameraSource {
    Sim,
    Index(u32),
    Path(PathBuf),
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraConfig {
    pub source: CameraSource,
    pub width_px: u32,
    pub height_px: u32,
    pub calibration: PathBuf,
    pub table_calibration: PathBuf,
}

/// The gripper marker: a painted ball on a short post on the gripper's back,
/// on the gripper axis, that the camera sees from above (docs/marker.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MarkerConfig {
    /// RGB of the ball
    pub colour: [u8; 3],
    /// ball radius (cm)
    pub radius_cm: f64,
    /// ball centre from the wrist axis, along the gripper axis away from the
    /// fingers (cm)
    pub offset_cm: f64,
    /// search this far around the pixel where dead reckoning puts the ball (px)
    pub search_px: f64,
    /// corrections at the approach before descending; 0 = open loop
    pub servo_steps: u32,
    /// stop correcting when the tip is seen this close to its target (cm)
    pub servo_tolerance_cm: f64,
    /// a second, smaller ball on the outside of one finger: the camera then
    /// sees the gripper open and close, and the motor calibration measures
    /// the gripper's timing too (none: the gripper keeps its nominal timing)
    pub finger: Option<FingerMarker>,
}

/// The finger marker: a ball on the outside of the finger on the arm's
/// left-hand side (looking out along the arm), [`FINGER_MARKER_AT`] of the
/// way from the wrist to the fingertip (docs/marker.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FingerMarker {
    /// RGB of the ball
    pub colour: [u8; 3],
    /// ball radius (cm)
    pub radius_cm: f64,
}

/// Chromaticity distance ([`crate::domain::chroma_distance`]) below
/// which two marker colours could be taken for one another.
pub const MARKER_CHROMA_APART: f64 = 0.3;

/// Which localizer finds the parts: the one type behind the config's
/// `localizer.kind` and every command's `--localizer`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LocalizerKind {
    Sift,
    Unet,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LocalizerConfig {
    pub kind: LocalizerKind,
    pub sift_ratio: f64,
    pub sift_min_inliers: u32,
    pub sift_models: PathBuf,
    pub unet_model: PathBuf,
    pub unet_threads: u32,
    pub onnxruntime: PathBuf,
    /// refine the U-Net's detections by aligning the class snapshots (`vision::refine`)
    pub unet_refine: bool,
    /// the refinement leaves out this many px inside each snapshot's outline
    pub refine_erode_px: u32,
    /// a U-Net detection whose snapshot aligns with a correlation below
    /// this is dropped (`vision::refine::RefineOptions::reject_below`)
    pub refine_reject_below: f64,
    /// a detection its whole snapshot matches too poorly is refined from
    /// one end of it when that end matches well (a part partly hidden;
    /// `vision::refine::RefineOptions::from_end`)
    pub refine_from_end: bool,
    /// a refinement that moves the centre farther (px) or turns the angle
    /// farther (deg) than this from the network's leaves the network's pose;
    /// `None`: `vision::refine::MAX_SHIFT_PX`, `MAX_TURN_DEG`
    pub refine_max_shift_px: Option<f64>,
    pub refine_max_turn_deg: Option<f64>,
    /// with the refinement: a circle the U-Net painted alone (no partner
    /// at the pair distance) at least this bright is looked for as a part
    /// by its snapshot (`vision::refine::PoseRefiner::search`); `None`:
    /// such circles are dropped
    pub lone_circles: Option<f64>,
}

/// The validated cell configuration (stage two).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CellConfig {
    /// the file it came from (for messages)
    pub source: PathBuf,
    pub geometry: Geometry,
    pub limits: JointLimits,
    pub motors: MotorModelConfig,
    pub table: TableToBase,
    pub workspace: Workspace,
    /// home pose: base, shoulder, elbow, wrist (rad), gripper (cm)
    pub home: crate::arm::Joints,
    pub grasp: GraspConfig,
    /// place location in the table frame (cm)
    pub place_cm: [f64; 2],
    pub cycle: CycleConfig,
    pub classes: Vec<ObjectClass>,
    pub serial: SerialConfig,
    pub camera: CameraConfig,
    pub marker: MarkerConfig,
    pub localizer: LocalizerConfig,
}

/// The default cell file shipped with pickcell, embedded so the binary runs anywhere.
pub const DEFAULT_CELL_TOML: &str = include_str!("../../config/cell.toml");
/// The name used in messages for the embedded default.
pub const DEFAULT_CELL_NAME: &str = "config/cell.toml (embedded default)";

impl CellConfig {
    /// Load and validate a cell file. Its relative paths (calibration,
    /// models, the ONNX Runtime library) are taken from the file's folder,
    /// so the same file works from any working directory.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            file: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        let mut cfg = Self::from_toml_str(&text, path)?;
        cfg.resolve_paths(&paths_folder(Some(path)));
        Ok(cfg)
    }

    /// The embedded default cell. Its relative paths are taken from the
    /// `config/` folder of the data root ([`data_root`]), where the shipped
    /// calibration, models and libraries are.
    pub fn default_cell() -> Result<Self, ConfigError> {
        let mut cfg = Self::from_toml_str(DEFAULT_CELL_TOML, Path::new(DEFAULT_CELL_NAME))?;
        cfg.resolve_paths(&paths_folder(None));
        Ok(cfg)
    }

    /// Make the file paths of the config absolute: a relative one is
    /// joined to `folder` (and `..` taken out, so messages name a plain
    /// path). Absolute paths stay as they are.
    pub fn resolve_paths(&mut self, folder: &Path) {
        for p in [
            &mut self.camera.calibration,
            &mut self.camera.table_calibration,
            &mut self.localizer.sift_models,
            &mut self.localizer.unet_model,
            &mut self.localizer.onnxruntime,
        ] {
            *p = resolve(folder, p);
        }
    }

    /// Parse and validate TOML text; `file` names it in errors.
    pub fn from_toml_str(text: &str, file: &Path) -> Result<Self, ConfigError> {
        let raw = parse_raw(text, file)?;
        validate(raw, file)
    }

    /// Look a class up by name.
    pub fn class(&self, name: &str) -> Option<&ObjectClass> {
        self.class_index(name).map(|i| &self.classes[i])
    }

    /// The index of the class called `name` in [`CellConfig::classes`].
    pub fn class_index(&self, name: &str) -> Option<usize> {
        self.classes.iter().position(|c| c.name == name)
    }
}

/// The folder a cell file's relative paths are taken from: the file's own
/// folder, or for the embedded default (`None`) `config/` under the data
/// root ([`data_root`]).
pub fn paths_folder(file: Option<&Path>) -> PathBuf {
    match file {
        None => data_root().join("config"),
        Some(path) => match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        },
    }
}

/// Names the folder the embedded default's files are found under: the
/// calibration, models and third-party libraries shipped with pickcell.
pub const DATA_ENV: &str = "PICKCELL_DATA";

/// The data root: `$PICKCELL_DATA` where set, else the source tree pickcell
/// was built from (so a built binary runs from any directory).
pub fn data_root() -> PathBuf {
    match std::env::var_os(DATA_ENV) {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => PathBuf::from(env!("CARGO_MANIFEST_DIR")),
    }
}

/// `path` taken from `folder` when relative, made absolute against the
/// working directory where `folder` is relative, `.` and `..` removed.
pub fn resolve(folder: &Path, path: &Path) -> PathBuf {
    use std::path::Component;
    let joined = if path.is_absolute() {
        path.to_path_buf()
    } else {
        folder.join(path)
    };
    let joined = if joined.is_absolute() {
        joined
    } else {
        match std::env::current_dir() {
            Ok(d) => d.join(joined),
            Err(_) => joined,
        }
    };
    let mut out = PathBuf::new();
    for c in joined.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    out.push(c);
                }
            }
            other => out.push(other),
        }
    }
    out
}

fn one_line(s: &str) -> String {
    s.split('\n')
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())]
        .bytes()
        .filter(|&b| b == b'\n')
        .count()
        + 1
}

/// Stage one: TOML text -> raw structs, with the key path of any type or unknown-key error.
pub fn parse_raw(text: &str, file: &Path) -> Result<raw::Cell, ConfigError> {
    // First a syntax-only pass so that syntax errors get their line.
    let value: toml::Table = toml::from_str(text).map_err(|e: toml::de::Error| {
        let line = e.span().map(|s| line_of(text, s.start)).unwrap_or(0);
        ConfigError::Syntax {
            file: file.to_path_buf(),
            line,
            reason: one_line(e.message()),
        }
    })?;
    let de = toml::Value::Table(value);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        ConfigError::Key {
            file: file.to_path_buf(),
            key,
            reason: one_line(inner.message()),
        }
    })
}

struct Check<'a> {
    file: &'a Path,
}

impl Check<'_> {
    fn err(&self, key: &str, reason: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.to_path_buf(),
            key: key.to_string(),
            reason: reason.into(),
        }
    }
    fn finite(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(key, format!("must be a finite number, got {v}")))
        }
    }
    fn positive(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        let v = self.finite(key, v)?;
        if v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(key, format!("must be positive, got {v}")))
        }
    }
    fn non_negative(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        let v = self.finite(key, v)?;
        if v >= 0.0 {
            Ok(v)
        } else {
            Err(self.err(key, format!("must not be negative, got {v}")))
        }
    }
    fn within(&self, key: &str, v: f64, lo: f64, hi: f64) -> Result<f64, ConfigError> {
        let v = self.finite(key, v)?;
        if v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(self.err(key, format!("must be within [{lo}, {hi}], got {v}")))
        }
    }
    fn range(&self, key: &str, r: [f64; 2]) -> Result<Range, ConfigError> {
        let min = self.finite(key, r[0])?;
        let max = self.finite(key, r[1])?;
        if min > max {
            return Err(self.err(key, format!("min {min} is greater than max {max}")));
        }
        Ok(Range { min, max })
    }
    fn deg_range(&self, key: &str, r: [f64; 2], span_max_deg: f64) -> Result<Range, ConfigError> {
        let r = self.range(key, r)?;
        if r.max - r.min > span_max_deg {
            return Err(self.err(
                key,
                format!(
                    "spans {} deg, more than the physical {span_max_deg} deg",
                    r.max - r.min
                ),
            ));
        }
        Ok(Range {
            min: r.min.to_radians(),
            max: r.max.to_radians(),
        })
    }
}

mod validate;
pub use validate::validate;

// The arm's models built from a cell file. They live here, not in `arm`,
// so that `arm` imports nothing above the domain types.

impl crate::arm::ArmModel {
    /// The kinematic model of the cell's arm.
    pub fn from_config(cfg: &CellConfig) -> Self {
        crate::arm::ArmModel {
            geometry: cfg.geometry,
            limits: cfg.limits,
            table: cfg.table,
            keepout: cfg.workspace.keepout.clone(),
            pitch_relax_rad: cfg.grasp.pitch_relax_rad,
        }
    }
}

impl crate::arm::grasp::GraspPlanner {
    /// The cell's grasp planner: its arm, grasp settings, workspace and place spot.
    pub fn from_config(cfg: &CellConfig) -> Self {
        crate::arm::grasp::GraspPlanner {
            model: crate::arm::ArmModel::from_config(cfg),
            grasp: cfg.grasp,
            workspace: cfg.workspace.clone(),
            gripper_cm: cfg.limits.gripper_cm,
            place_cm: cfg.place_cm,
        }
    }
}
