//! The motors file: the `[motors]` table of a cell file on its own, as
//! `calibrate motors` writes it and `--motors FILE` reads it back. It is
//! checked exactly as the same keys of a cell file are (the same units and
//! bounds), and its errors name the file and the key.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{
    CellConfig, ConfigError, DEFAULT_CELL_TOML, MotorModelConfig, parse_raw, raw, validate,
};
use crate::arm::motion::MotorModel;

/// The `[motors]` keys of a cell file, as `calibrate motors` writes them.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorsFile {
    pub motors: raw::Motors,
}

impl MotorsFile {
    /// The file of a motor model (rates in deg/s and cm/s, rounded to
    /// three decimals; lags to whole ms).
    pub fn from_model(m: &MotorModelConfig) -> MotorsFile {
        let j = |i: usize| raw::JointMotor {
            up_deg_s: round3(m.rates[i].up_per_s.to_degrees()),
            down_deg_s: round3(m.rates[i].down_per_s.to_degrees()),
            backlash_deg: round3(m.rates[i].backlash.to_degrees()),
            lag_ms: Some(m.rates[i].lag_ms.round()),
        };
        MotorsFile {
            motors: raw::Motors {
                start_lag_ms: m.start_lag_ms.round(),
                max_move_ms: m.max_move_ms,
                split_long_moves: m.split_long_moves,
                base: j(0),
                shoulder: j(1),
                elbow: j(2),
                wrist: j(3),
                gripper: raw::GripperMotor {
                    open_cm_s: round3(m.rates[4].up_per_s),
                    close_cm_s: round3(m.rates[4].down_per_s),
                    lag_ms: Some(m.rates[4].lag_ms.round()),
                },
            },
        }
    }

    /// The file's text: `header` (each line a comment), then the TOML.
    pub fn to_text(&self, header: &str) -> Result<String, toml::ser::Error> {
        let mut text: String = header.lines().map(|l| format!("# {l}\n")).collect();
        text.push_str(&toml::to_string_pretty(self)?);
        Ok(text)
    }

    /// Write the file to `path` (its folder made if needed).
    pub fn write(&self, path: &Path, header: &str) -> Result<(), ConfigError> {
        let failed = |reason: String| ConfigError::Write {
            file: path.to_path_buf(),
            reason,
        };
        let text = self.to_text(header).map_err(|e| failed(e.to_string()))?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| failed(e.to_string()))?;
        }
        std::fs::write(path, text).map_err(|e| failed(e.to_string()))
    }
}

/// The cell's motor model: the config's nominal one, or the one in a motors
/// file (checked as a cell file's `[motors]`), with the cell's joint limits.
pub fn load_motor_model(cfg: &CellConfig, file: Option<&Path>) -> Result<MotorModel, ConfigError> {
    let Some(p) = file else {
        return Ok(MotorModel::new(cfg.motors, cfg.limits));
    };
    let text = std::fs::read_to_string(p).map_err(|e| ConfigError::Read {
        file: p.to_path_buf(),
        reason: e.to_string(),
    })?;
    // the same syntax and key errors as a cell file's
    let table = parse_raw_motors(&text, p)?;
    let mut raw = parse_raw(DEFAULT_CELL_TOML, p)?;
    raw.motors = table.motors;
    let checked = validate(raw, p)?;
    Ok(MotorModel::new(checked.motors, cfg.limits))
}

fn parse_raw_motors(text: &str, file: &Path) -> Result<MotorsFile, ConfigError> {
    toml::from_str(text).map_err(|e: toml::de::Error| ConfigError::Key {
        file: file.to_path_buf(),
        key: "motors".into(),
        reason: super::one_line(e.message()),
    })
}

fn round3(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_motors_file_reads_back_as_the_same_model() {
        let cfg = CellConfig::default_cell().unwrap();
        let mut m = cfg.motors;
        m.rates[2].up_per_s *= 1.1;
        m.rates[4].lag_ms = 37.0;
        let dir = std::env::temp_dir().join(format!("pickcell-motors-{}", std::process::id()));
        let path = dir.join("sub/motors.toml");
        MotorsFile::from_model(&m)
            .write(&path, "measured by a test\nsecond line")
            .unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.starts_with("# measured by a test\n# second line\n"),
            "{text}"
        );
        let back = load_motor_model(&cfg, Some(&path)).unwrap();
        for i in 0..5 {
            let (a, b) = (back.cfg.rates[i], m.rates[i]);
            assert!((a.up_per_s - b.up_per_s).abs() < 1e-4, "motor {i}");
            assert!((a.down_per_s - b.down_per_s).abs() < 1e-4, "motor {i}");
        }
        assert_eq!(back.cfg.rates[4].lag_ms, 37.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_bad_motors_file_names_the_file_and_the_key() {
        let cfg = CellConfig::default_cell().unwrap();
        let dir = std::env::temp_dir().join(format!("pickcell-badmotors-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("motors.toml");
        let mut file = MotorsFile::from_model(&cfg.motors);
        file.motors.elbow.up_deg_s = -3.0;
        std::fs::write(&path, file.to_text("").unwrap()).unwrap();
        let e = load_motor_model(&cfg, Some(&path)).unwrap_err().to_string();
        assert!(
            e.contains("motors.toml") && e.contains("motors.elbow.up_deg_s"),
            "{e}"
        );
        std::fs::write(&path, "[motors]\nbogus = 1\n").unwrap();
        let e = load_motor_model(&cfg, Some(&path)).unwrap_err().to_string();
        assert!(e.contains("motors.toml") && e.contains("bogus"), "{e}");
        let e = load_motor_model(&cfg, Some(&dir.join("none.toml"))).unwrap_err();
        assert!(matches!(e, ConfigError::Read { .. }), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
