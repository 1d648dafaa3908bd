//! The cell configuration, in two stages.
//!
//! Stage one (`raw`) mirrors `config/cell.toml` with serde and rejects unknown
//! keys; stage two (`CellConfig`) holds checked values in the units the rest of
//! pickcell uses (radians inside, cm, ms). Every failure is a [`ConfigError`]
//! that names the file, the key and the reason, so an integrator editing a
//! cell file gets one line that says what to fix.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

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
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleConfig {
    pub policy: PickPolicy,
    pub place_zone_cm: f64,
    pub pick_confirm_cm: f64,
    pub place_confirm_cm: f64,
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
pub const DEFAULT_CELL_TOML: &str = include_str!("../config/cell.toml");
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

/// Stage two: raw structs -> checked config with units.
pub fn validate(raw: raw::Cell, file: &Path) -> Result<CellConfig, ConfigError> {
    let c = Check { file };
    let a = &raw.arm;
    let geometry = Geometry {
        shoulder_height_cm: c.non_negative("arm.shoulder_height_cm", a.shoulder_height_cm)?,
        shoulder_offset_cm: c.finite("arm.shoulder_offset_cm", a.shoulder_offset_cm)?,
        upper_arm_cm: c.positive("arm.upper_arm_cm", a.upper_arm_cm)?,
        forearm_cm: c.positive("arm.forearm_cm", a.forearm_cm)?,
        gripper_cm: c.positive("arm.gripper_cm", a.gripper_cm)?,
        gripper_max_open_cm: c.positive("arm.gripper_max_open_cm", a.gripper_max_open_cm)?,
    };

    let j = &raw.joints;
    let limits = JointLimits {
        rotary_rad: [
            c.deg_range("joints.base_deg", j.base_deg, 360.0)?,
            c.deg_range("joints.shoulder_deg", j.shoulder_deg, 360.0)?,
            c.deg_range("joints.elbow_deg", j.elbow_deg, 360.0)?,
            c.deg_range("joints.wrist_deg", j.wrist_deg, 360.0)?,
        ],
        gripper_cm: c.range("joints.gripper_cm", j.gripper_cm)?,
    };
    if limits.gripper_cm.min < 0.0 || limits.gripper_cm.max > geometry.gripper_max_open_cm {
        return Err(c.err(
            "joints.gripper_cm",
            format!(
                "must lie within [0, arm.gripper_max_open_cm = {}]",
                geometry.gripper_max_open_cm
            ),
        ));
    }

    let m = &raw.motors;
    let start_lag_ms = c.within("motors.start_lag_ms", m.start_lag_ms, 0.0, 2000.0)?;
    let lag = |name: &str, v: Option<f64>| -> Result<f64, ConfigError> {
        match v {
            Some(v) => c.within(&format!("motors.{name}.lag_ms"), v, 0.0, 2000.0),
            None => Ok(start_lag_ms),
        }
    };
    let joint_rate = |name: &str, jm: &raw::JointMotor| -> Result<MotorRate, ConfigError> {
        Ok(MotorRate {
            lag_ms: lag(name, jm.lag_ms)?,
            up_per_s: c
                .positive(&format!("motors.{name}.up_deg_s"), jm.up_deg_s)?
                .to_radians(),
            down_per_s: c
                .positive(&format!("motors.{name}.down_deg_s"), jm.down_deg_s)?
                .to_radians(),
            backlash: c
                .within(
                    &format!("motors.{name}.backlash_deg"),
                    jm.backlash_deg,
                    0.0,
                    45.0,
                )?
                .to_radians(),
        })
    };
    let motors = MotorModelConfig {
        rates: [
            joint_rate("base", &m.base)?,
            joint_rate("shoulder", &m.shoulder)?,
            joint_rate("elbow", &m.elbow)?,
            joint_rate("wrist", &m.wrist)?,
            MotorRate {
                up_per_s: c.positive("motors.gripper.open_cm_s", m.gripper.open_cm_s)?,
                down_per_s: c.positive("motors.gripper.close_cm_s", m.gripper.close_cm_s)?,
                backlash: 0.0,
                lag_ms: lag("gripper", m.gripper.lag_ms)?,
            },
        ],
        start_lag_ms,
        max_move_ms: m.max_move_ms,
        split_long_moves: m.split_long_moves,
    };
    if motors.max_move_ms == 0 || motors.max_move_ms > 60_000 {
        return Err(c.err(
            "motors.max_move_ms",
            format!("must be within [1, 60000], got {}", motors.max_move_ms),
        ));
    }
    if (motors.max_move_ms as f64) <= motors.start_lag_ms {
        return Err(c.err(
            "motors.max_move_ms",
            "must be longer than motors.start_lag_ms, or no move can make progress",
        ));
    }
    for (i, r) in motors.rates.iter().enumerate() {
        if (motors.max_move_ms as f64) <= r.lag_ms {
            return Err(c.err(
                &format!("motors.{}.lag_ms", MOTOR_NAMES[i]),
                "must be shorter than motors.max_move_ms, or no move can make progress",
            ));
        }
    }

    let t = &raw.table;
    let table = TableToBase {
        base_x_cm: c.finite("table.base_x_cm", t.base_x_cm)?,
        base_y_cm: c.finite("table.base_y_cm", t.base_y_cm)?,
        base_yaw_rad: c
            .within("table.base_yaw_deg", t.base_yaw_deg, -360.0, 360.0)?
            .to_radians(),
    };

    let w = &raw.workspace;
    let mut keepout = Vec::new();
    for (i, k) in w.keepout.iter().enumerate() {
        let key = |f: &str| format!("workspace.keepout[{i}].{f}");
        if k.name.trim().is_empty() {
            return Err(c.err(&key("name"), "must not be empty"));
        }
        keepout.push(Keepout {
            name: k.name.clone(),
            x_cm: c.range(&key("x_cm"), k.x_cm)?,
            y_cm: c.range(&key("y_cm"), k.y_cm)?,
            z_cm: c.range(&key("z_cm"), k.z_cm)?,
        });
    }
    let workspace = Workspace {
        x_cm: c.range("workspace.x_cm", w.x_cm)?,
        y_cm: c.range("workspace.y_cm", w.y_cm)?,
        keepout,
    };

    let h = &raw.home;
    let home = crate::arm::Joints {
        base_rad: c.finite("home.base_deg", h.base_deg)?.to_radians(),
        shoulder_rad: c.finite("home.shoulder_deg", h.shoulder_deg)?.to_radians(),
        elbow_rad: c.finite("home.elbow_deg", h.elbow_deg)?.to_radians(),
        wrist_rad: c.finite("home.wrist_deg", h.wrist_deg)?.to_radians(),
        gripper_cm: c.finite("home.gripper_cm", h.gripper_cm)?,
    };
    let home_deg = [h.base_deg, h.shoulder_deg, h.elbow_deg, h.wrist_deg];
    for (i, key) in ["base_deg", "shoulder_deg", "elbow_deg", "wrist_deg"]
        .iter()
        .enumerate()
    {
        let r = limits.rotary_rad[i];
        if !r.contains(home_deg[i].to_radians()) {
            return Err(c.err(
                &format!("home.{key}"),
                format!(
                    "{} is outside joints.{key} [{:.1}, {:.1}]",
                    home_deg[i],
                    r.min.to_degrees(),
                    r.max.to_degrees()
                ),
            ));
        }
    }
    if !limits.gripper_cm.contains(h.gripper_cm) {
        return Err(c.err(
            "home.gripper_cm",
            format!(
                "{} is outside joints.gripper_cm [{}, {}]",
                h.gripper_cm, limits.gripper_cm.min, limits.gripper_cm.max
            ),
        ));
    }

    let g = &raw.grasp;
    let grasp = GraspConfig {
        approach_height_cm: c.within(
            "grasp.approach_height_cm",
            g.approach_height_cm,
            0.0,
            30.0,
        )?,
        grip_margin_cm: c.within("grasp.grip_margin_cm", g.grip_margin_cm, 0.0, 4.5)?,
        open_extra_cm: c.within("grasp.open_extra_cm", g.open_extra_cm, 0.0, 4.5)?,
        grip_height_cm: c.within(
            "grasp.grip_height_cm",
            g.grip_height_cm,
            -crate::arm::kinematics::MAX_PRESS_CM,
            10.0,
        )?,
        angle_tolerance_rad: c
            .within(
                "grasp.angle_tolerance_deg",
                g.angle_tolerance_deg,
                0.0,
                90.0,
            )?
            .to_radians(),
        pitch_preferred_rad: c
            .within(
                "grasp.pitch_preferred_deg",
                g.pitch_preferred_deg,
                -90.0,
                0.0,
            )?
            .to_radians(),
        pitch_relax_rad: c
            .within("grasp.pitch_relax_deg", g.pitch_relax_deg, 0.0, 90.0)?
            .to_radians(),
    };

    let place_cm = [
        c.finite("place.x_cm", raw.place.x_cm)?,
        c.finite("place.y_cm", raw.place.y_cm)?,
    ];

    let cy = &raw.cell;
    let cycle = CycleConfig {
        policy: match cy.policy.as_str() {
            "nearest" => PickPolicy::Nearest,
            "class" => PickPolicy::Class,
            "order" => PickPolicy::Order,
            other => {
                return Err(c.err(
                    "cell.policy",
                    format!("must be `nearest`, `class` or `order`, got `{other}`"),
                ));
            }
        },
        place_zone_cm: c.within("cell.place_zone_cm", cy.place_zone_cm, 0.0, 30.0)?,
        pick_confirm_cm: c.within("cell.pick_confirm_cm", cy.pick_confirm_cm, 0.1, 10.0)?,
        place_confirm_cm: c.within("cell.place_confirm_cm", cy.place_confirm_cm, 0.1, 10.0)?,
    };

    if raw.classes.is_empty() {
        return Err(c.err("classes", "at least one object class is needed"));
    }
    let mut classes: Vec<ObjectClass> = Vec::new();
    for (i, k) in raw.classes.iter().enumerate() {
        let key = |f: &str| format!("classes[{i}].{f}");
        if k.name.trim().is_empty() || k.name.contains(char::is_whitespace) {
            return Err(c.err(&key("name"), "must be a non-empty word without spaces"));
        }
        if classes.iter().any(|o| o.name == k.name) {
            return Err(c.err(&key("name"), format!("class `{}` is defined twice", k.name)));
        }
        let length_cm = c.positive(&key("length_cm"), k.length_cm)?;
        let width_cm = c.positive(&key("width_cm"), k.width_cm)?;
        if width_cm > length_cm {
            return Err(c.err(
                &key("width_cm"),
                format!("width {width_cm} is greater than length {length_cm} (long axis first)"),
            ));
        }
        let grip_width_cm = c.positive(&key("grip_width_cm"), k.grip_width_cm)?;
        if grip_width_cm + grasp.grip_margin_cm > limits.gripper_cm.max {
            return Err(c.err(
                &key("grip_width_cm"),
                format!(
                    "{grip_width_cm} + grasp.grip_margin_cm does not fit the gripper's {} cm opening",
                    limits.gripper_cm.max
                ),
            ));
        }
        let sym = c.finite(&key("symmetry_deg"), k.symmetry_deg)?;
        if ![90.0, 180.0, 360.0].contains(&sym) {
            return Err(c.err(
                &key("symmetry_deg"),
                format!("must be 90, 180 or 360, got {sym}"),
            ));
        }
        classes.push(ObjectClass {
            name: k.name.clone(),
            length_cm,
            width_cm,
            height_cm: c.positive(&key("height_cm"), k.height_cm)?,
            grip_width_cm,
            symmetry_rad: sym.to_radians(),
            colour: k.colour,
        });
    }

    let s = &raw.serial;
    if s.port.trim().is_empty() {
        return Err(c.err("serial.port", "must not be empty"));
    }
    if !(1200..=4_000_000).contains(&s.baud) {
        return Err(c.err(
            "serial.baud",
            format!("must be within [1200, 4000000], got {}", s.baud),
        ));
    }
    if s.response_timeout_ms == 0 || s.response_timeout_ms > 10_000 {
        return Err(c.err(
            "serial.response_timeout_ms",
            format!("must be within [1, 10000], got {}", s.response_timeout_ms),
        ));
    }
    if s.retries > 50 {
        return Err(c.err(
            "serial.retries",
            format!("must be at most 50, got {}", s.retries),
        ));
    }
    let serial = SerialConfig {
        port: s.port.clone(),
        baud: s.baud,
        response_timeout_ms: s.response_timeout_ms,
        retries: s.retries,
        done_timeout_margin_ms: s.done_timeout_margin_ms,
    };

    let cam = &raw.camera;
    let source = match cam.source.as_str() {
        "sim" => CameraSource::Sim,
        s if !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) => {
            CameraSource::Index(s.parse().map_err(|_| c.err("camera.source", "bad index"))?)
        }
        "" => return Err(c.err("camera.source", "must be `sim`, an index or a device path")),
        s => CameraSource::Path(PathBuf::from(s)),
    };
    if cam.width_px == 0 || cam.height_px == 0 || cam.width_px > 8192 || cam.height_px > 8192 {
        return Err(c.err(
            "camera.width_px",
            format!(
                "resolution {}x{} is not a camera resolution",
                cam.width_px, cam.height_px
            ),
        ));
    }
    let camera = CameraConfig {
        source,
        width_px: cam.width_px,
        height_px: cam.height_px,
        calibration: PathBuf::from(&cam.calibration),
        table_calibration: PathBuf::from(&cam.table_calibration),
    };

    let m = &raw.marker;
    if m.servo_steps > 10 {
        return Err(c.err(
            "marker.servo_steps",
            format!("must be at most 10, got {}", m.servo_steps),
        ));
    }
    let marker = MarkerConfig {
        colour: m.colour,
        radius_cm: c.within("marker.radius_cm", m.radius_cm, 0.2, 5.0)?,
        offset_cm: c.within("marker.offset_cm", m.offset_cm, 0.0, 10.0)?,
        search_px: c.within("marker.search_px", m.search_px, 5.0, 2000.0)?,
        servo_steps: m.servo_steps,
        servo_tolerance_cm: c.within(
            "marker.servo_tolerance_cm",
            m.servo_tolerance_cm,
            0.01,
            5.0,
        )?,
        finger: match (m.finger_colour, m.finger_radius_cm) {
            (None, None) => None,
            (None, Some(_)) => {
                return Err(c.err(
                    "marker.finger_radius_cm",
                    "is set but marker.finger_colour is not: set both, or neither when no finger marker is fitted",
                ));
            }
            (Some(colour), r) => Some(FingerMarker {
                colour,
                radius_cm: c.within("marker.finger_radius_cm", r.unwrap_or(0.5), 0.2, 2.0)?,
            }),
        },
    };
    let saturated = |key: &str, colour: [u8; 3]| {
        let [r, g, b] = colour.map(f64::from);
        let sum = r + g + b;
        let spread = r.max(g).max(b) - r.min(g).min(b);
        if sum < 150.0 || spread < 100.0 {
            return Err(c.err(
                key,
                format!(
                    "{colour:?} is too dark or too grey to be told from the table and the parts: use a saturated colour"
                ),
            ));
        }
        Ok(())
    };
    saturated("marker.colour", m.colour)?;
    if let Some(f) = marker.finger {
        saturated("marker.finger_colour", f.colour)?;
        if crate::domain::chroma_distance(m.colour, f.colour) < MARKER_CHROMA_APART {
            return Err(c.err(
                "marker.finger_colour",
                format!(
                    "{:?} is too close to marker.colour {:?} to tell the two balls apart: use another hue",
                    f.colour, m.colour
                ),
            ));
        }
    }

    let l = &raw.localizer;
    let kind = match l.kind.as_str() {
        "sift" => LocalizerKind::Sift,
        "unet" => LocalizerKind::Unet,
        other => {
            return Err(c.err(
                "localizer.kind",
                format!("must be `sift` or `unet`, got `{other}`"),
            ));
        }
    };
    let localizer = LocalizerConfig {
        kind,
        sift_ratio: c.within("localizer.sift_ratio", l.sift_ratio, 0.1, 1.0)?,
        sift_min_inliers: l.sift_min_inliers,
        sift_models: PathBuf::from(&l.sift_models),
        unet_model: PathBuf::from(&l.unet_model),
        unet_threads: l.unet_threads,
        onnxruntime: PathBuf::from(&l.onnxruntime),
        unet_refine: l.unet_refine,
        refine_erode_px: l.refine_erode_px.unwrap_or(1),
    };
    if localizer.refine_erode_px > 10 {
        return Err(c.err(
            "localizer.refine_erode_px",
            "must be within [0, 10] px (snapshot parts are a few tens of px wide)",
        ));
    }
    if localizer.sift_min_inliers < 4 {
        return Err(c.err(
            "localizer.sift_min_inliers",
            "must be at least 4 (a homography needs four points)",
        ));
    }
    if localizer.unet_threads == 0 || localizer.unet_threads > 64 {
        return Err(c.err("localizer.unet_threads", "must be within [1, 64]"));
    }

    let cfg = CellConfig {
        source: file.to_path_buf(),
        geometry,
        limits,
        motors,
        table,
        workspace,
        home,
        grasp,
        place_cm,
        cycle,
        classes,
        serial,
        camera,
        marker,
        localizer,
    };
    check_place_on_table(&cfg, &c)?;
    check_place_reachable(&cfg, &c)?;
    Ok(cfg)
}

/// The place spot lies on the table: within `workspace`, the part of the
/// table the camera sees (a place spot off it can never be confirmed).
fn check_place_on_table(cfg: &CellConfig, c: &Check) -> Result<(), ConfigError> {
    let ws = &cfg.workspace;
    for (i, (axis, r)) in [("x_cm", ws.x_cm), ("y_cm", ws.y_cm)]
        .into_iter()
        .enumerate()
    {
        let v = cfg.place_cm[i];
        if !r.contains(v) {
            return Err(c.err(
                &format!("place.{axis}"),
                format!(
                    "{v}: the place spot is off the table (workspace.{axis} is {}..{} cm)",
                    r.min, r.max
                ),
            ));
        }
    }
    Ok(())
}

/// The arm reaches the place spot for every class, at the heights the cycle
/// places at (`GraspPlanner::plan_place`: the release height and the
/// approach above it).
fn check_place_reachable(cfg: &CellConfig, c: &Check) -> Result<(), ConfigError> {
    let planner = crate::arm::grasp::GraspPlanner::from_config(cfg);
    for class in &cfg.classes {
        if let Err(e) = planner.plan_place(class) {
            return Err(c.err(
                "place",
                format!(
                    "the arm cannot reach the place spot ({}, {}) cm with a `{}`: {e}",
                    cfg.place_cm[0], cfg.place_cm[1], class.name
                ),
            ));
        }
    }
    Ok(())
}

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
