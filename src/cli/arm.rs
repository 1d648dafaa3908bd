//! `config check`, `ik`, `fk`, `workspace` and `plan`: the arm model at the
//! command line, in degrees and table-frame cm.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use nalgebra::Point3;
use serde_json::json;

use pickcell::arm::grasp::{GraspPlanner, ObjectPose};
use pickcell::arm::motion::{JointState, MotorModel, PlanMode};
use pickcell::arm::{ArmModel, Joints};
use pickcell::config::{self, CellConfig};

use super::load_config;
use super::num;

#[derive(Subcommand, Debug)]
pub enum ConfigCmd {
    /// Validate a cell file and print the effective config
    Check {
        /// The file to check (default: --config, else the embedded default)
        file: Option<PathBuf>,
        /// Print JSON
        #[arg(long)]
        json: bool,
    },
}

pub fn config_cmd(c: ConfigCmd, global: Option<&Path>) -> Result<ExitCode> {
    let ConfigCmd::Check { file, json } = c;
    let path = file.as_deref().or(global);
    let (text, name) = match path {
        Some(p) => (
            std::fs::read_to_string(p).map_err(|e| config::ConfigError::Read {
                file: p.to_path_buf(),
                reason: e.to_string(),
            }),
            p.to_path_buf(),
        ),
        None => (
            Ok(config::DEFAULT_CELL_TOML.to_string()),
            PathBuf::from(config::DEFAULT_CELL_NAME),
        ),
    };
    let checked = text.and_then(|t| {
        let raw = config::parse_raw(&t, &name)?;
        let mut cfg = config::validate(raw.clone(), &name)?;
        // the files as `pick` and `dry-run` will open them
        cfg.resolve_paths(&config::paths_folder(path));
        Ok((raw, cfg))
    });
    match checked {
        Ok((raw, cfg)) => {
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&json!({
                        "file": name.display().to_string(),
                        "valid": true,
                        "config": raw,
                    }))?
                );
            } else {
                println!("{}: valid", name.display());
                print_summary(&cfg);
                println!(
                    "files: camera {}, table {}, SIFT models {}, U-Net {}, ONNX Runtime {}",
                    cfg.camera.calibration.display(),
                    cfg.camera.table_calibration.display(),
                    cfg.localizer.sift_models.display(),
                    cfg.localizer.unet_model.display(),
                    cfg.localizer.onnxruntime.display()
                );
                println!("\neffective config:\n{}", toml::to_string_pretty(&raw)?);
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            if json {
                println!(
                    "{}",
                    json!({"file": name.display().to_string(), "valid": false, "error": e.to_string()})
                );
                Ok(ExitCode::from(1))
            } else {
                Err(e.into())
            }
        }
    }
}

fn print_summary(cfg: &CellConfig) {
    let g = &cfg.geometry;
    let model = ArmModel::from_config(cfg);
    let home = model.fk_table(&cfg.home);
    println!(
        "arm: shoulder {:.1} cm above table, links {:.1} + {:.1} + {:.1} cm, base at table ({:.1}, {:.1}) cm facing {:.0} deg",
        g.shoulder_height_cm,
        g.upper_arm_cm,
        g.forearm_cm,
        g.gripper_cm,
        cfg.table.base_x_cm,
        cfg.table.base_y_cm,
        cfg.table.base_yaw_rad.to_degrees()
    );
    println!(
        "home tip at table ({:.2}, {:.2}, {:.2}) cm, pitch {:.1} deg; {} classes; {} keep-out zones",
        home.tip_cm[0],
        home.tip_cm[1],
        home.tip_cm[2],
        home.pitch_rad.to_degrees(),
        cfg.classes.len(),
        cfg.workspace.keepout.len()
    );
}

#[derive(Args, Debug)]
pub struct IkArgs {
    /// Tip x in the table frame (cm)
    #[arg(allow_hyphen_values = true, value_parser = num::finite)]
    pub x: f64,
    /// Tip y in the table frame (cm)
    #[arg(allow_hyphen_values = true, value_parser = num::finite)]
    pub y: f64,
    /// Tip z above the table (cm)
    #[arg(allow_hyphen_values = true, value_parser = num::finite)]
    pub z: f64,
    /// Preferred approach pitch (deg; -90 = straight down, the config default)
    #[arg(long, allow_hyphen_values = true, value_parser = num::finite)]
    pub pitch: Option<f64>,
    /// Use the sequential (one motor at a time) plan for the motor ms
    #[arg(long)]
    pub sequential: bool,
    /// Print JSON
    #[arg(long)]
    pub json: bool,
}

pub fn ik(a: IkArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    let model = ArmModel::from_config(&cfg);
    let pitch = a
        .pitch
        .map(f64::to_radians)
        .unwrap_or(cfg.grasp.pitch_preferred_rad);
    let sol = match model.ik_table(Point3::new(a.x, a.y, a.z), pitch) {
        Ok(s) => s,
        Err(e) => {
            if a.json {
                println!("{}", json!({"reachable": false, "error": e.to_string()}));
            } else {
                eprintln!(
                    "pickcell: ({}, {}, {}) cm is not reachable: {e}",
                    a.x, a.y, a.z
                );
            }
            return Ok(ExitCode::from(2));
        }
    };
    let joints = Joints {
        gripper_cm: cfg.home.gripper_cm,
        ..sol.joints
    };
    let motor = MotorModel::new(cfg.motors, cfg.limits);
    let mode = if a.sequential {
        PlanMode::Sequential
    } else {
        PlanMode::Concurrent
    };
    let plan = motor
        .plan(&JointState::at(cfg.home), &joints, mode)
        .context("planning the motor move from home")?;
    // One MOVE's worth per motor: the sum over split moves.
    let mut motor_ms = [0i64; 5];
    for m in &plan.moves {
        for i in 0..5 {
            motor_ms[i] += m[i] as i64;
        }
    }
    let tip = model.fk_table(&joints);
    let d = joints.to_deg_array();
    if a.json {
        println!(
            "{}",
            json!({
                "reachable": true,
                "base_deg": d[0], "shoulder_deg": d[1], "elbow_deg": d[2], "wrist_deg": d[3],
                "pitch_deg": sol.pitch_rad.to_degrees(),
                "relaxed": sol.relaxed,
                "elbow_up": sol.elbow_up,
                "tip_cm": tip.tip_cm,
                "motor_ms": motor_ms,
                "moves": plan.moves,
            })
        );
    } else {
        println!(
            "joints (deg): base {:.2}  shoulder {:.2}  elbow {:.2}  wrist {:.2}",
            d[0], d[1], d[2], d[3]
        );
        println!(
            "pitch {:.2} deg{}; elbow {}",
            sol.pitch_rad.to_degrees(),
            if sol.relaxed { " (relaxed)" } else { "" },
            if sol.elbow_up { "up" } else { "down" }
        );
        println!(
            "tip (table cm): ({:.3}, {:.3}, {:.3})",
            tip.tip_cm[0], tip.tip_cm[1], tip.tip_cm[2]
        );
        println!("motor ms from home (base shoulder elbow wrist gripper): {motor_ms:?}");
        println!("MOVE commands: {:?}", plan.moves);
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct FkArgs {
    /// Base angle (deg)
    #[arg(allow_hyphen_values = true, value_parser = num::finite)]
    pub base: f64,
    /// Shoulder angle (deg)
    #[arg(allow_hyphen_values = true, value_parser = num::finite)]
    pub shoulder: f64,
    /// Elbow angle (deg)
    #[arg(allow_hyphen_values = true, value_parser = num::finite)]
    pub elbow: f64,
    /// Wrist angle (deg)
    #[arg(allow_hyphen_values = true, value_parser = num::finite)]
    pub wrist: f64,
    /// Print JSON
    #[arg(long)]
    pub json: bool,
}

pub fn fk(a: FkArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    let model = ArmModel::from_config(&cfg);
    let j = Joints::from_deg(a.base, a.shoulder, a.elbow, a.wrist, 0.0);
    let within = model.check_limits(&j);
    let t = model.fk_table(&j);
    if a.json {
        println!(
            "{}",
            json!({
                "tip_cm": t.tip_cm,
                "pitch_deg": t.pitch_rad.to_degrees(),
                "within_limits": within.is_ok(),
            })
        );
    } else {
        println!(
            "tip (table cm): ({:.3}, {:.3}, {:.3}); pitch {:.2} deg",
            t.tip_cm[0],
            t.tip_cm[1],
            t.tip_cm[2],
            t.pitch_rad.to_degrees()
        );
        if let Err(e) = within {
            println!("warning: {e}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct WorkspaceArgs {
    /// Output PNG
    #[arg(long, value_name = "OUT")]
    pub png: PathBuf,
    /// Tip height of the map (cm above the table)
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true, value_parser = num::finite)]
    pub z: f64,
}

pub fn workspace(a: WorkspaceArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    pickcell::plot::draw_workspace(&cfg, a.z, &a.png)?;
    println!("wrote {}", a.png.display());
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct PlanArgs {
    /// Object centre x in the table frame (cm)
    #[arg(default_value_t = 13.0, allow_hyphen_values = true, value_parser = num::finite)]
    pub x: f64,
    /// Object centre y in the table frame (cm)
    #[arg(default_value_t = 10.0, allow_hyphen_values = true, value_parser = num::finite)]
    pub y: f64,
    /// Direction of the object's long axis in the table frame (deg); default: radial
    #[arg(long, allow_hyphen_values = true, value_parser = num::finite)]
    pub angle: Option<f64>,
    /// Object class (default: the first in the config)
    #[arg(long)]
    pub class: Option<String>,
    /// Move one motor at a time (the baseline)
    #[arg(long)]
    pub sequential: bool,
    /// Print JSON
    #[arg(long)]
    pub json: bool,
}

pub fn plan(a: PlanArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(config)?;
    let class = match &a.class {
        Some(n) => cfg.class(n).with_context(|| {
            format!(
                "unknown class `{n}` (classes in {}: {})",
                cfg.source.display(),
                cfg.classes
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })?,
        None => &cfg.classes[0],
    };
    let planner = GraspPlanner::from_config(&cfg);
    let angle = a
        .angle
        .map(f64::to_radians)
        .unwrap_or_else(|| planner.model.radial_dir_table(a.x, a.y));
    let pose = ObjectPose {
        x_cm: a.x,
        y_cm: a.y,
        angle_rad: angle,
    };
    let pick = planner.plan_pick(class, &pose)?;
    let place = planner.plan_place(class)?;
    let motor = MotorModel::new(cfg.motors, cfg.limits);
    let mode = if a.sequential {
        PlanMode::Sequential
    } else {
        PlanMode::Concurrent
    };
    let steps: [(&str, Joints); 9] = [
        ("pick approach", pick.approach),
        ("pick descend", pick.at),
        ("pick close", pick.actuated),
        ("pick lift", pick.lift),
        ("place approach", place.approach),
        ("place descend", place.at),
        ("place open", place.actuated),
        ("place lift", place.lift),
        ("home", cfg.home),
    ];
    let mut state = JointState::at(cfg.home);
    let mut rows = Vec::new();
    let mut total_ms = 0u64;
    for (name, target) in steps {
        let p = motor
            .plan(&state, &target, mode)
            .with_context(|| format!("planning step `{name}`"))?;
        total_ms += p.duration_ms();
        rows.push((name, target, p.moves.clone(), p.duration_ms()));
        state = p.expected;
    }
    if a.json {
        let steps: Vec<_> = rows
            .iter()
            .map(|(n, j, m, d)| {
                json!({"step": n, "joints_deg": j.to_deg_array(), "moves": m, "duration_ms": d})
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "class": class.name,
                "object_cm": [a.x, a.y],
                "deviation_deg": pick.deviation_rad.to_degrees(),
                "steps": steps,
                "total_ms": total_ms,
            }))?
        );
    } else {
        println!(
            "pick of `{}` at ({:.1}, {:.1}) cm, long axis {:.1} deg from radial; place at ({:.1}, {:.1}) cm; {} moves",
            class.name,
            a.x,
            a.y,
            pick.deviation_rad.to_degrees(),
            cfg.place_cm[0],
            cfg.place_cm[1],
            if a.sequential {
                "sequential"
            } else {
                "concurrent"
            }
        );
        println!(
            "{:<15} {:>8} {:>8} {:>8} {:>8} {:>7}  {:>7}  MOVE ms",
            "step", "base", "shoulder", "elbow", "wrist", "grip cm", "time ms"
        );
        for (n, j, m, d) in &rows {
            let v = j.to_deg_array();
            println!(
                "{:<15} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>7.2}  {:>7}  {:?}",
                n, v[0], v[1], v[2], v[3], v[4], d, m
            );
        }
        println!("total motor time {:.1} s", total_ms as f64 / 1000.0);
    }
    Ok(ExitCode::SUCCESS)
}
