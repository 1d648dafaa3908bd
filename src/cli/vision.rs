//! `sim-camera`, `calibrate camera|table`, `sift-model` and `locate`: the
//! vision layer at the command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;

use opencv::core::MatTraitConst;
use pickcell::config::CellConfig;
use pickcell::sim::camera::{BoardPose, RenderOptions, SimCamera, Surface, TrueCamera};
use pickcell::sim::world::{ScatterOptions, World};
use pickcell::vision::Frame;
use pickcell::vision::calibration::{
    self, BoardSpec, CameraCalibration, TableCalibration, TableMap,
};
use pickcell::vision::sift::{SiftLocalizer, SiftModel, SiftOptions};
use pickcell::vision::source::{expand_images, read_bgr, write_image};

use super::load_config;
use super::num;

/// Options that pick the simulated camera.
#[derive(Args, Debug, Clone)]
pub struct SimCameraOpts {
    /// Seed of the simulated camera's true parameters (the shipped calibration is for seed 1)
    #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = num::seed)]
    pub camera_seed: u64,
    /// Table surface: plastic-plate, anti-slip-grey, anti-slip-green, wooden-slats, old-desk, carpet,
    /// a picture file, or a folder of pictures (one chosen by the scene seed)
    #[arg(long, default_value = "plastic-plate")]
    pub surface: String,
    /// Sensor noise (grey levels, standard deviation)
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true, value_parser = num::non_negative)]
    pub noise: f64,
    /// Gaussian blur sigma (px)
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = num::non_negative)]
    pub blur: f64,
    /// Keep the lighting constant between frames
    #[arg(long)]
    pub steady_light: bool,
}

impl SimCameraOpts {
    pub fn build(&self, cfg: &CellConfig, seed: u64) -> Result<SimCamera> {
        let surface = match Surface::from_name(&self.surface) {
            Some(s) => s,
            None => {
                let mut p = PathBuf::from(&self.surface);
                if p.is_dir() {
                    let files = expand_images(&self.surface)?;
                    p = files[(seed as usize) % files.len()].clone();
                }
                if !p.is_file() {
                    bail!(
                        "--surface `{}`: not a surface name (plastic-plate, anti-slip-grey, anti-slip-green, wooden-slats, old-desk, carpet) nor a picture file",
                        self.surface
                    );
                }
                Surface::Picture(p)
            }
        };
        let opts = RenderOptions {
            surface,
            lighting_change: !self.steady_light,
            noise_sigma: self.noise,
            blur_sigma_px: self.blur,
            ..RenderOptions::default()
        };
        Ok(SimCamera::new(
            cfg,
            TrueCamera::for_cell(cfg, self.camera_seed),
            opts,
        )?)
    }
}

#[derive(Subcommand, Debug)]
pub enum SimCameraCmd {
    /// Print the simulated camera's TRUE parameters (what calibration should recover)
    Truth {
        /// Seed of the simulated camera's true parameters
        #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = num::seed)]
        camera_seed: u64,
    },
    /// Render a scattered scene and print the true object poses in pixels
    Scene {
        #[command(flatten)]
        cam: SimCameraOpts,
        /// Scene seed (object poses, lighting, noise)
        #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = num::seed)]
        seed: u64,
        /// Number of objects
        #[arg(long, default_value_t = 5, allow_negative_numbers = true, value_parser = num::count)]
        objects: usize,
        /// Only these classes (repeatable)
        #[arg(long = "class")]
        classes: Vec<String>,
        /// Leave the arm out of the picture
        #[arg(long)]
        no_arm: bool,
        /// Output picture
        #[arg(long, default_value = "scene.png")]
        out: PathBuf,
        /// Print JSON
        #[arg(long)]
        json: bool,
    },
    /// Render chessboard views for `calibrate camera`
    Boards {
        #[command(flatten)]
        cam: SimCameraOpts,
        /// Inner corners, COLSxROWS
        #[arg(long, default_value = "9x6")]
        board: String,
        #[arg(long, default_value_t = 25.0, allow_negative_numbers = true, value_parser = num::positive)]
        square_mm: f64,
        #[arg(long, default_value_t = 15, allow_negative_numbers = true, value_parser = num::positive_count)]
        count: usize,
        #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = num::seed)]
        seed: u64,
        /// Output folder
        #[arg(long, default_value = "sim-boards")]
        out: PathBuf,
    },
    /// Render a chessboard lying flat on the table at a known position, for `calibrate table`
    TableBoard {
        #[command(flatten)]
        cam: SimCameraOpts,
        #[arg(long, default_value = "9x6")]
        board: String,
        #[arg(long, default_value_t = 20.0, allow_negative_numbers = true, value_parser = num::positive)]
        square_mm: f64,
        /// Table position (cm) of the first inner corner, X,Y
        #[arg(long, default_value = "7,15", allow_hyphen_values = true, value_parser = parse_pair)]
        origin_cm: [f64; 2],
        #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = num::seed)]
        seed: u64,
        #[arg(long, default_value = "sim-table-board.png")]
        out: PathBuf,
    },
}

fn parse_pair(s: &str) -> std::result::Result<[f64; 2], String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != 2 {
        return Err(format!("expected X,Y, got `{s}`"));
    }
    let a = num::finite(parts[0])?;
    let b = num::finite(parts[1])?;
    Ok([a, b])
}

fn parse_board(s: &str, square_mm: f64) -> Result<BoardSpec> {
    Ok(BoardSpec::parse(s, square_mm)?)
}

pub fn sim_camera(c: SimCameraCmd, global: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(global)?;
    match c {
        SimCameraCmd::Truth { camera_seed } => {
            let t = TrueCamera::for_cell(&cfg, camera_seed);
            println!("{}", serde_json::to_string_pretty(&t)?);
        }
        SimCameraCmd::Scene {
            cam,
            seed,
            objects,
            classes,
            no_arm,
            out,
            json,
        } => {
            let camera = cam.build(&cfg, seed)?;
            let mut idx = Vec::new();
            for name in &classes {
                match cfg.classes.iter().position(|c| &c.name == name) {
                    Some(i) => idx.push(i),
                    None => bail!("--class `{name}`: not a class of {}", cfg.source.display()),
                }
            }
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let world = World::scatter(
                &cfg,
                &ScatterOptions {
                    count: objects,
                    classes: idx,
                    ..ScatterOptions::default()
                },
                &mut rng,
            );
            let arm = if no_arm { None } else { Some(cfg.home) };
            let t = Instant::now();
            let m = camera.render(&world, arm.as_ref(), seed)?;
            let ms = t.elapsed().as_secs_f64() * 1000.0;
            write_image(&out, &m)?;
            let truth: Vec<_> = world
                .objects
                .iter()
                .enumerate()
                .filter_map(|(i, o)| {
                    let (c, a) = camera.true_object_px(&world, i)?;
                    Some(json!({
                        "class": cfg.classes[o.class].name,
                        "x_cm": o.x_cm, "y_cm": o.y_cm,
                        "angle_deg": o.angle_rad.to_degrees(),
                        "center_px": c, "angle_px_deg": a,
                    }))
                })
                .collect();
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(
                        &json!({"image": out.display().to_string(), "render_ms": ms, "objects": truth})
                    )?
                );
            } else {
                println!(
                    "{}: {} objects, rendered in {ms:.1} ms",
                    out.display(),
                    truth.len()
                );
                for t in &truth {
                    println!(
                        "  {:<12} table ({:6.2}, {:6.2}) cm  px ({:7.2}, {:7.2})  angle {:7.2} deg",
                        t["class"].as_str().unwrap_or(""),
                        t["x_cm"].as_f64().unwrap_or(0.0),
                        t["y_cm"].as_f64().unwrap_or(0.0),
                        t["center_px"][0].as_f64().unwrap_or(0.0),
                        t["center_px"][1].as_f64().unwrap_or(0.0),
                        t["angle_px_deg"].as_f64().unwrap_or(0.0)
                    );
                }
            }
        }
        SimCameraCmd::Boards {
            cam,
            board,
            square_mm,
            count,
            seed,
            out,
        } => {
            let spec = parse_board(&board, square_mm)?;
            let camera = cam.build(&cfg, seed)?;
            let poses =
                camera.calibration_poses(spec.cols, spec.rows, square_mm / 10.0, count, seed);
            if poses.len() < count {
                bail!("could only place {} of {count} boards in view", poses.len());
            }
            std::fs::create_dir_all(&out).with_context(|| format!("{}", out.display()))?;
            for (i, p) in poses.iter().enumerate() {
                let m = camera.render_board(p, seed.wrapping_add(i as u64))?;
                let f = out.join(format!("board{:02}.png", i + 1));
                write_image(&f, &m)?;
            }
            println!("{}: {} chessboard views", out.display(), poses.len());
        }
        SimCameraCmd::TableBoard {
            cam,
            board,
            square_mm,
            origin_cm,
            seed,
            out,
        } => {
            let spec = parse_board(&board, square_mm)?;
            let camera = cam.build(&cfg, seed)?;
            let pose = BoardPose::flat(
                spec.cols,
                spec.rows,
                square_mm / 10.0,
                origin_cm[0],
                origin_cm[1],
            );
            let m = camera.render_board(&pose, seed)?;
            write_image(&out, &m)?;
            println!(
                "{}: {} board, {square_mm} mm squares, first inner corner at ({}, {}) cm, x along table +x, y along table -y",
                out.display(),
                board,
                origin_cm[0],
                origin_cm[1]
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Subcommand, Debug)]
pub enum CalibrateCmd {
    /// Motor rates per direction, start lag and backlash, measured on the arm
    Motors(super::cell::CalibrateMotorsArgs),
    /// Camera intrinsics and distortion from chessboard pictures
    Camera {
        /// Pictures: a glob, a folder or one file
        #[arg(long)]
        images: String,
        /// Inner corners, COLSxROWS
        #[arg(long, default_value = "9x6")]
        board: String,
        #[arg(long, default_value_t = 25.0, allow_negative_numbers = true, value_parser = num::positive)]
        square_mm: f64,
        /// Keep fx/fy = 1 (OpenCV's CALIB_FIX_ASPECT_RATIO)
        #[arg(long)]
        fix_aspect: bool,
        #[arg(long, default_value = "calibration/camera.toml")]
        out: PathBuf,
        /// Replace --out when it exists (else it is kept and nothing is computed)
        #[arg(long)]
        force: bool,
        #[arg(long)]
        json: bool,
    },
    /// Pixel -> table cm homography from a board on the table or marked points
    Table {
        /// Picture of the table
        #[arg(long)]
        image: PathBuf,
        /// Chessboard lying on the table, inner corners COLSxROWS
        #[arg(long, conflicts_with = "points")]
        board: Option<String>,
        #[arg(long, default_value_t = 20.0, allow_negative_numbers = true, value_parser = num::positive)]
        square_mm: f64,
        /// Table position (cm) of the board's first inner corner (the one nearest the picture's top-left), X,Y
        #[arg(long, value_parser = parse_pair, default_value = "7,15", allow_hyphen_values = true)]
        origin_cm: [f64; 2],
        /// Table direction of the board's x axis (deg, CCW from table +x)
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = num::finite)]
        board_angle_deg: f64,
        /// Marked points file: lines `u_px v_px x_cm y_cm`
        #[arg(long)]
        points: Option<PathBuf>,
        /// Camera calibration (default: the config's camera.calibration)
        #[arg(long)]
        camera: Option<PathBuf>,
        /// Output (default: the config's camera.table_calibration)
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace the output when it exists (else it is kept and nothing is computed)
        #[arg(long)]
        force: bool,
        #[arg(long)]
        json: bool,
    },
}

/// Refuse to overwrite a calibration file unless `--force`: it is the
/// result of a session at the cell, and a mistyped command would lose it.
fn keep_existing(out: &Path, force: bool, what: &str) -> Result<()> {
    if !force && out.exists() {
        bail!(
            "{}: a {what} is already there and is kept; pass --force to replace it, or --out another file",
            out.display()
        );
    }
    Ok(())
}

fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

pub fn calibrate(c: CalibrateCmd, global: Option<&Path>) -> Result<ExitCode> {
    match c {
        CalibrateCmd::Motors(a) => return super::cell::calibrate_motors_cmd(a, global),
        CalibrateCmd::Camera {
            images,
            board,
            square_mm,
            fix_aspect,
            out,
            force,
            json,
        } => {
            let spec = parse_board(&board, square_mm)?;
            let files = expand_images(&images)?;
            keep_existing(&out, force, "camera calibration")?;
            let cal = calibration::calibrate_camera(&files, &spec, fix_aspect)?;
            cal.save(
                &out,
                &format!(
                    "pickcell camera calibration: pinhole + OpenCV distortion (k1 k2 p1 p2 k3)\nmade by: {}",
                    command_line()
                ),
            )?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&json!({
                        "fx": cal.fx, "fy": cal.fy, "cx": cal.cx, "cy": cal.cy,
                        "dist": cal.dist, "rms_px": cal.rms_px,
                        "views_used": cal.views.iter().map(|v| &v.image).collect::<Vec<_>>(),
                        "views_rejected": cal.views_rejected,
                        "per_view_rms_px": cal.views.iter().map(|v| v.rms_px).collect::<Vec<_>>(),
                        "out": out.display().to_string(),
                    }))?
                );
            } else {
                println!(
                    "fx {:.3}  fy {:.3}  cx {:.3}  cy {:.3} px",
                    cal.fx, cal.fy, cal.cx, cal.cy
                );
                println!("dist {:?}", cal.dist);
                println!(
                    "RMS reprojection error {:.4} px over {} views",
                    cal.rms_px,
                    cal.views.len()
                );
                for v in &cal.views {
                    println!("  {:<50} {:.4} px", v.image, v.rms_px);
                }
                for r in &cal.views_rejected {
                    println!("  {r:<50} skipped: no complete board");
                }
                println!("wrote {}", out.display());
            }
        }
        CalibrateCmd::Table {
            image,
            board,
            square_mm,
            origin_cm,
            board_angle_deg,
            points,
            camera,
            out,
            force,
            json,
        } => {
            let cfg = load_config(global)?;
            let cam_file = camera.unwrap_or(cfg.camera.calibration.clone());
            let out = out.unwrap_or(cfg.camera.table_calibration.clone());
            let cam = CameraCalibration::load(&cam_file)?;
            keep_existing(&out, force, "table calibration")?;
            let table: TableCalibration = match (board, points) {
                (Some(b), None) => {
                    let spec = parse_board(&b, square_mm)?;
                    let m = read_bgr(&image)?;
                    calibration::calibrate_table_board(
                        &cam,
                        &m,
                        &image,
                        &calibration::BoardOnTable {
                            board: spec,
                            origin_cm,
                            x_axis_deg: board_angle_deg,
                        },
                    )?
                }
                (None, Some(p)) => {
                    let pts = calibration::read_points(&p)?;
                    calibration::calibrate_table(&cam, &pts)?
                }
                _ => bail!("give either --board COLSxROWS (with --origin-cm) or --points FILE"),
            };
            table.save(
                &out,
                &format!(
                    "pickcell table calibration: undistorted px -> table cm, and the camera pose\ncamera calibration: {}\nmade by: {}",
                    cam_file.display(),
                    command_line()
                ),
            )?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&json!({
                        "homography": table.homography,
                        "camera_position_cm": table.camera_position_cm,
                        "residual_rms_mm": table.residual_rms_mm,
                        "residual_max_mm": table.residual_max_mm,
                        "points": table.points,
                        "out": out.display().to_string(),
                    }))?
                );
            } else {
                println!(
                    "{} points, residual RMS {:.3} mm, max {:.3} mm; camera at ({:.2}, {:.2}, {:.2}) cm",
                    table.points,
                    table.residual_rms_mm,
                    table.residual_max_mm,
                    table.camera_position_cm[0],
                    table.camera_position_cm[1],
                    table.camera_position_cm[2]
                );
                println!("wrote {}", out.display());
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct SiftModelArgs {
    /// Class name (from the config's classes when rendered from the simulated camera)
    #[arg(long = "class")]
    pub class: Vec<String>,
    /// All classes of the config
    #[arg(long)]
    pub all: bool,
    /// Cut the snapshot out of this picture instead of rendering it
    #[arg(long)]
    pub image: Option<PathBuf>,
    /// Rectangle in --image: X,Y,W,H (px); its centre is the object's centre
    #[arg(long, allow_hyphen_values = true)]
    pub rect: Option<String>,
    /// With --image: the part lay at this angle on the table (deg from table
    /// +x, e.g. 0 against a straightedge along x); its axis in the snapshot
    /// is then computed through the calibration and written beside it
    /// (<class>.toml), for the U-Net refinement and SIFT angles
    #[arg(long, allow_hyphen_values = true, value_parser = num::finite)]
    pub table_angle_deg: Option<f64>,
    /// Output folder (default: the config's localizer.sift_models)
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub cam: SimCameraOpts,
}

/// Snapshot size of the SIFT paper (px).
const SNAP_W: u32 = 320;
const SNAP_H: u32 = 240;

pub fn sift_model(a: SiftModelArgs, global: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(global)?;
    let out_dir = a.out.clone().unwrap_or(cfg.localizer.sift_models.clone());
    let classes: Vec<String> = if a.all {
        cfg.classes.iter().map(|c| c.name.clone()).collect()
    } else {
        a.class.clone()
    };
    if classes.is_empty() {
        bail!("name a class with --class NAME (or --all)");
    }
    std::fs::create_dir_all(&out_dir).with_context(|| out_dir.display().to_string())?;
    if let Some(img) = &a.image {
        let Some(rect) = &a.rect else {
            bail!("--image needs --rect X,Y,W,H around the object");
        };
        if classes.len() != 1 {
            bail!("--image makes one snapshot: give exactly one --class");
        }
        let r: Vec<i32> = rect
            .split(',')
            .map(|s| s.trim().parse::<i32>())
            .collect::<std::result::Result<_, _>>()
            .with_context(|| format!("--rect `{rect}`: expected X,Y,W,H in px"))?;
        if r.len() != 4 || r[2] <= 0 || r[3] <= 0 {
            bail!("--rect `{rect}`: expected X,Y,W,H with positive W,H");
        }
        let m = read_bgr(img)?;
        let snap = pickcell::vision::sift::snapshot_from_rect(&m, [r[0], r[1], r[2], r[3]])?;
        let p = out_dir.join(format!("{}.png", classes[0]));
        write_image(&p, &snap)?;
        let axis = match a.table_angle_deg {
            None => None,
            Some(t) => {
                let Some(class) = cfg.classes.iter().find(|c| c.name == classes[0]) else {
                    bail!(
                        "--table-angle-deg needs the class's height: `{}` is not a class of {}",
                        classes[0],
                        cfg.source.display()
                    );
                };
                let map = TableMap::load(&cfg.camera.calibration, &cfg.camera.table_calibration)?;
                let centre = [
                    f64::from(r[0]) + f64::from(r[2] - 1) / 2.0,
                    f64::from(r[1]) + f64::from(r[3] - 1) / 2.0,
                ];
                let axis = pickcell::vision::sift::snapshot_axis_deg(
                    &map,
                    centre,
                    class.height_cm,
                    t,
                    r[3] > r[2],
                )
                .with_context(|| format!("--rect `{rect}`: its centre does not see the table"))?;
                println!("axis {axis:.3} deg in the snapshot (part at {t} deg on the table)");
                Some(axis)
            }
        };
        pickcell::vision::sift::write_snapshot_axis(
            &p,
            axis,
            &format!(
                "pickcell sift-model --image {} --rect {rect}",
                img.display()
            ),
        )?;
        println!(
            "{}: {}x{} from {}",
            p.display(),
            snap.cols(),
            snap.rows(),
            img.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    if a.table_angle_deg.is_some() {
        bail!(
            "--table-angle-deg goes with --image: rendered snapshots are exact top views along +u"
        );
    }
    let scene_cam = TrueCamera::for_cell(&cfg, a.cam.camera_seed);
    for name in &classes {
        let Some(ci) = cfg.classes.iter().position(|c| &c.name == name) else {
            bail!("--class `{name}`: not a class of {}", cfg.source.display());
        };
        let snap = render_snapshot(&cfg, &scene_cam, ci, &a.cam)?;
        let p = out_dir.join(format!("{name}.png"));
        write_image(&p, &snap)?;
        // an exact top view, long axis along +u: no axis file
        pickcell::vision::sift::write_snapshot_axis(&p, None, "pickcell sift-model")?;
        println!("{}: {SNAP_W}x{SNAP_H} top view", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// The SIFT paper's snapshot: the object alone on black, seen straight from
/// above by an ideal camera with the scene camera's scale, centred, long axis along +u.
fn render_snapshot(
    cfg: &CellConfig,
    scene: &TrueCamera,
    class: usize,
    opts: &SimCameraOpts,
) -> Result<opencv::core::Mat> {
    let c = &cfg.classes[class];
    let ws = &cfg.workspace;
    let (x0, y0) = (
        (ws.x_cm.min + ws.x_cm.max) / 2.0,
        (ws.y_cm.min + ws.y_cm.max) / 2.0,
    );
    let height = scene.position_cm[2] - c.height_cm;
    let snap = TrueCamera {
        width_px: SNAP_W,
        height_px: SNAP_H,
        fx: scene.fx,
        fy: scene.fy,
        cx: (SNAP_W as f64 - 1.0) / 2.0,
        cy: (SNAP_H as f64 - 1.0) / 2.0,
        dist: [0.0; 5],
        position_cm: [x0, y0, c.height_cm + height],
        rotation: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
    };
    let options = RenderOptions {
        black_background: true,
        lighting_change: false,
        shadows: false,
        draw_arm: false,
        noise_sigma: opts.noise.min(1.0),
        ..RenderOptions::default()
    };
    let cam = SimCamera::new(cfg, snap, options)?;
    let world = World {
        objects: vec![pickcell::sim::world::WorldObject {
            class,
            x_cm: x0,
            y_cm: y0,
            z_cm: 0.0,
            angle_rad: 0.0,
            held: false,
        }],
    };
    Ok(cam.render(&world, None, 7)?)
}

#[derive(Args, Debug)]
pub struct LocateArgs {
    /// Pictures (files, globs or folders)
    #[arg(required = true)]
    pub images: Vec<String>,
    /// Localizer: sift, or unet (the config's `localizer.unet_model`; its
    /// detections refined as `localizer.unet_refine` says)
    #[arg(long, value_enum, default_value_t = pickcell::config::LocalizerKind::Sift)]
    pub localizer: pickcell::config::LocalizerKind,
    /// unet: report the circles' pose, without the snapshot refinement
    #[arg(long)]
    pub no_refine: bool,
    /// Use this snapshot for a class instead of the database (repeatable): CLASS=PNG
    #[arg(long = "model")]
    pub models: Vec<String>,
    /// Lowe's ratio (default: the config's localizer.sift_ratio)
    #[arg(long, allow_negative_numbers = true, value_parser = num::ratio)]
    pub ratio: Option<f64>,
    /// Fewest inliers (default: the config's localizer.sift_min_inliers)
    #[arg(long, allow_negative_numbers = true, value_parser = num::min_inliers)]
    pub min_inliers: Option<usize>,
    /// One JSON line per picture
    #[arg(long)]
    pub json: bool,
    /// Annotated picture (with several images: OUT-<n>.png)
    #[arg(long)]
    pub annotate: Option<PathBuf>,
}

/// One `--model CLASS=PNG`: the class must be one of the config's, the
/// picture named.
fn model_pair<'a>(cfg: &CellConfig, m: &'a str) -> Result<(&'a str, &'a str)> {
    let known = || {
        cfg.classes
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let Some((class, path)) = m.split_once('=') else {
        bail!("--model `{m}`: expected CLASS=PNG (classes: {})", known());
    };
    let class = class.trim();
    if class.is_empty() {
        bail!(
            "--model `{m}`: no class before `=` (classes of {}: {})",
            cfg.source.display(),
            known()
        );
    }
    if cfg.class(class).is_none() {
        bail!(
            "--model `{m}`: `{class}` is not a class of {} (classes: {})",
            cfg.source.display(),
            known()
        );
    }
    if path.trim().is_empty() {
        bail!("--model `{m}`: no picture after `=`");
    }
    Ok((class, path))
}

/// Build the SIFT localizer from `--model` pairs or the config's database.
pub fn build_sift(
    cfg: &CellConfig,
    models: &[String],
    ratio: Option<f64>,
    min_inliers: Option<usize>,
) -> Result<SiftLocalizer> {
    let mut opts = SiftOptions::from_config(cfg);
    if let Some(r) = ratio {
        opts.ratio = r;
    }
    if let Some(m) = min_inliers {
        opts.min_inliers = m;
    }
    let list = if models.is_empty() {
        let names: Vec<String> = cfg.classes.iter().map(|c| c.name.clone()).collect();
        pickcell::vision::sift::load_database(&cfg.localizer.sift_models, &names, &opts)?
    } else {
        let mut v: Vec<SiftModel> = Vec::new();
        for m in models {
            let (class, path) = model_pair(cfg, m)?;
            if v.iter().any(|k| k.class == class) {
                bail!("--model `{m}`: class `{class}` is given twice");
            }
            v.push(SiftModel::load(class, Path::new(path), &opts)?);
        }
        v
    };
    Ok(SiftLocalizer::new(list, opts)?)
}

/// The file an annotated picture of image `n` goes to.
fn annotated_path(out: &Path, n: usize, many: bool) -> PathBuf {
    if !many {
        return out.to_path_buf();
    }
    let stem = out
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("annotated");
    let ext = out.extension().and_then(|s| s.to_str()).unwrap_or("png");
    out.with_file_name(format!("{stem}-{}.{ext}", n + 1))
}

/// `locate --localizer unet`: the U-Net, its detections refined unless
/// `--no-refine` or the config says otherwise.
/// Every picture the `locate` arguments name, in order.
fn image_files(patterns: &[String]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for p in patterns {
        files.extend(expand_images(p)?);
    }
    Ok(files)
}

fn locate_unet(a: &LocateArgs, cfg: &CellConfig) -> Result<ExitCode> {
    use pickcell::vision::Localizer;
    use pickcell::vision::unet::{UnetLocalizer, UnetOptions};
    let mut loc = UnetLocalizer::new(&UnetOptions::from_config(&cfg.localizer))?;
    if cfg.localizer.unet_refine && !a.no_refine {
        let r = pickcell::vision::refine::PoseRefiner::from_config(cfg, &loc.refine_classes())?;
        loc.set_refiner(Some(r));
    }
    let files = image_files(&a.images)?;
    let many = files.len() > 1;
    let mut unread = 0;
    for (n, f) in files.iter().enumerate() {
        let Some(frame) = read_frame(f, n, a.json, &mut unread) else {
            continue;
        };
        let t = Instant::now();
        let dets = loc.locate(&frame)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if let Some(out) = &a.annotate {
            write_image(
                &annotated_path(out, n, many),
                &pickcell::vision::draw::annotate(&frame.image, &dets)?,
            )?;
        }
        if a.json {
            println!(
                "{}",
                json!({"image": f.display().to_string(), "ms": ms, "detections": dets})
            );
        } else {
            println!("{}: {} found in {ms:.1} ms", f.display(), dets.len());
            for d in &dets {
                println!(
                    "  {:<12} centre ({:7.2}, {:7.2}) px  angle {:7.2} deg  score {:.2}  {}",
                    d.class,
                    d.center_px[0],
                    d.center_px[1],
                    d.angle_deg,
                    d.score,
                    d.method.how()
                );
            }
        }
    }
    Ok(locate_exit(unread, files.len()))
}

/// Read picture `n` of `locate`; one that cannot be read (missing, not a
/// picture, too large) is reported on one line naming it and skipped.
fn read_frame(f: &Path, n: usize, json: bool, unread: &mut usize) -> Option<Frame> {
    match read_bgr(f).and_then(|m| Frame::new(m, n as u64, 0.0, f.display().to_string())) {
        Ok(frame) => Some(frame),
        Err(e) => {
            *unread += 1;
            if json {
                println!(
                    "{}",
                    json!({"image": f.display().to_string(), "error": e.to_string()})
                );
            } else {
                eprintln!("pickcell: skipped {e}");
            }
            None
        }
    }
}

/// Exit 1 when some pictures could not be read (the others were located).
fn locate_exit(unread: usize, total: usize) -> ExitCode {
    if unread == 0 {
        return ExitCode::SUCCESS;
    }
    eprintln!("pickcell: {unread} of {total} pictures could not be read (see above)");
    ExitCode::from(1)
}

pub fn locate(a: LocateArgs, global: Option<&Path>) -> Result<ExitCode> {
    let cfg = load_config(global)?;
    let unet = a.localizer == pickcell::config::LocalizerKind::Unet;
    if unet && (!a.models.is_empty() || a.ratio.is_some() || a.min_inliers.is_some()) {
        bail!(
            "--model, --ratio and --min-inliers are SIFT settings; they do not go with --localizer unet"
        );
    }
    if !unet && a.no_refine {
        bail!("--no-refine is a U-Net setting; it does not go with --localizer sift");
    }
    if unet {
        return locate_unet(&a, &cfg);
    }
    let mut loc = build_sift(&cfg, &a.models, a.ratio, a.min_inliers)?;
    let files = image_files(&a.images)?;
    let many = files.len() > 1;
    let mut unread = 0;
    for (n, f) in files.iter().enumerate() {
        let Some(frame) = read_frame(f, n, a.json, &mut unread) else {
            continue;
        };
        let t = Instant::now();
        let hits = loc.locate_detailed(&frame.image)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if let Some(out) = &a.annotate {
            write_image(
                &annotated_path(out, n, many),
                &pickcell::vision::sift::annotate(&frame.image, &hits)?,
            )?;
        }
        if a.json {
            let dets: Vec<_> = hits
                .iter()
                .map(|h| {
                    let d = &h.detection;
                    json!({
                        "class": d.class, "center_px": d.center_px,
                        "center_minmax_px": d.center_minmax_px,
                        "angle_deg": d.angle_deg, "score": d.score, "inliers": d.inliers,
                    })
                })
                .collect();
            println!(
                "{}",
                json!({"image": f.display().to_string(), "ms": ms, "detections": dets})
            );
        } else {
            println!("{}: {} found in {ms:.1} ms", f.display(), hits.len());
            for h in &hits {
                let d = &h.detection;
                let mm = d.center_minmax_px.unwrap_or([f64::NAN; 2]);
                println!(
                    "  {:<12} centre ({:7.2}, {:7.2}) px  min/max centre ({:7.2}, {:7.2})  angle {:7.2} deg  inliers {}  score {:.2}",
                    d.class,
                    d.center_px[0],
                    d.center_px[1],
                    mm[0],
                    mm[1],
                    d.angle_deg,
                    d.inliers.unwrap_or(0),
                    d.score
                );
            }
        }
    }
    Ok(locate_exit(unread, files.len()))
}

#[derive(Args, Debug)]
pub struct BenchSiftArgs {
    /// Frames to time (320x240 each)
    #[arg(long, default_value_t = 100, allow_negative_numbers = true, value_parser = num::positive_count)]
    pub frames: usize,
    /// Objects per scene
    #[arg(long, default_value_t = 3, allow_negative_numbers = true, value_parser = num::count)]
    pub objects: usize,
    /// Untimed frames first
    #[arg(long, default_value_t = 5, allow_negative_numbers = true, value_parser = num::count)]
    pub warmup: usize,
    /// Folder for the frames and their truth (for scripts/bench_sift.py)
    #[arg(long, default_value = "target/bench-sift")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = num::seed)]
    pub seed: u64,
    /// Print JSON
    #[arg(long)]
    pub json: bool,
}

/// CPU time this process has used (user + system, ms), from /proc (Linux;
/// 10 ms ticks, so only totals over many frames mean anything).
fn process_cpu_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // fields after the command name in parentheses
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) * 10.0)
}

/// A true object in a frame: class and centre (px).
type Truth = (String, [f64; 2]);

/// Match detections to the truth of one frame: (centre errors homography,
/// min/max, false positives).
fn score_frame(
    dets: &[pickcell::vision::Detection],
    truth: &[Truth],
) -> (Vec<f64>, Vec<f64>, usize) {
    let mut used = vec![false; truth.len()];
    let (mut h, mut mm, mut fp) = (Vec::new(), Vec::new(), 0);
    for d in dets {
        let best = truth
            .iter()
            .enumerate()
            .filter(|(i, t)| !used[*i] && t.0 == d.class)
            .map(|(i, t)| (i, (t.1[0] - d.center_px[0]).hypot(t.1[1] - d.center_px[1])))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((i, e)) if e < 15.0 => {
                used[i] = true;
                h.push(e);
                if let Some(m) = d.center_minmax_px {
                    mm.push((truth[i].1[0] - m[0]).hypot(truth[i].1[1] - m[1]));
                }
            }
            _ => fp += 1,
        }
    }
    (h, mm, fp)
}

pub fn bench_sift(a: BenchSiftArgs, global: Option<&Path>) -> Result<ExitCode> {
    use opencv::core::{Mat, Rect};
    let cfg = load_config(global)?;
    let cam = SimCamera::for_cell(&cfg, 1)?;
    // objects in the middle of the table, seen by the central 320x240 window
    let mut inner = cfg.clone();
    inner.workspace.x_cm.min = 8.0;
    inner.workspace.x_cm.max = 22.0;
    inner.workspace.y_cm.min = 5.0;
    inner.workspace.y_cm.max = 15.0;
    inner.workspace.keepout.clear();
    let crop = Rect::new(160, 120, 320, 240);
    std::fs::create_dir_all(&a.out).with_context(|| a.out.display().to_string())?;
    let mut frames: Vec<(Mat, Vec<Truth>)> = Vec::new();
    let mut truth_json = Vec::new();
    let mut render_ms = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let total = a.frames + a.warmup;
    while frames.len() < total {
        let world = World::scatter(
            &inner,
            &ScatterOptions {
                count: a.objects,
                margin_cm: 0.5,
                place_clear_cm: 0.0,
                ..ScatterOptions::default()
            },
            &mut rng,
        );
        let seed = frames.len() as u64 + a.seed * 100_000;
        let t_render = Instant::now();
        let full = cam.render(&world, None, seed)?;
        render_ms.push(t_render.elapsed().as_secs_f64() * 1e3);
        let m = Mat::roi(&full, crop)?.try_clone()?;
        let mut truth = Vec::new();
        for (i, o) in world.objects.iter().enumerate() {
            if let Some((c, _)) = cam.true_object_px(&world, i) {
                let p = [c[0] - crop.x as f64, c[1] - crop.y as f64];
                let inside = p[0] > 10.0 && p[1] > 10.0 && p[0] < 310.0 && p[1] < 230.0;
                if inside {
                    truth.push((cfg.classes[o.class].name.clone(), p));
                }
            }
        }
        let name = format!("frame{:03}.png", frames.len());
        write_image(&a.out.join(&name), &m)?;
        truth_json.push(json!({
            "image": name,
            "objects": truth.iter().map(|(c, p)| json!({"class": c, "center_px": p})).collect::<Vec<_>>(),
        }));
        frames.push((m, truth));
    }
    std::fs::write(
        a.out.join("truth.json"),
        serde_json::to_string_pretty(&json!({"warmup": a.warmup, "frames": truth_json}))?,
    )?;
    let t_load = Instant::now();
    let mut loc = build_sift(&cfg, &[], None, None)?;
    let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
    let mut times = Vec::new();
    let (mut det_ms, mut match_ms, mut fit_ms) = (Vec::new(), Vec::new(), Vec::new());
    let (mut h_err, mut mm_err, mut fp, mut n_truth) = (Vec::new(), Vec::new(), 0, 0);
    let mut cpu_start = None;
    for (k, (m, truth)) in frames.iter().enumerate() {
        if k == a.warmup {
            cpu_start = process_cpu_ms();
        }
        let t = Instant::now();
        let hits = loc.locate_detailed(m)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if k < a.warmup {
            continue;
        }
        times.push(ms);
        det_ms.push(loc.last_timing.detect_ms);
        match_ms.push(loc.last_timing.match_ms);
        fit_ms.push(loc.last_timing.fit_ms);
        let dets: Vec<_> = hits.into_iter().map(|h| h.detection).collect();
        let (h, mm, f) = score_frame(&dets, truth);
        n_truth += truth.len();
        h_err.extend(h);
        mm_err.extend(mm);
        fp += f;
    }
    let cpu_per_frame = match (cpu_start, process_cpu_ms()) {
        (Some(a0), Some(a1)) if !times.is_empty() => (a1 - a0) / times.len() as f64,
        _ => f64::NAN,
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let maxf = |v: &[f64]| v.iter().cloned().fold(0.0, f64::max);
    let p90 = {
        let mut t = times.clone();
        t.sort_by(|a, b| a.total_cmp(b));
        t.get((t.len() * 9 / 10).min(t.len().saturating_sub(1)))
            .copied()
            .unwrap_or(f64::NAN)
    };
    let summary = json!({
        "impl": "rust",
        "frames": times.len(),
        "median_ms": pickcell::stats::median(&times).unwrap_or(f64::NAN),
        "cpu_ms_per_frame": cpu_per_frame,
        "p90_ms": p90,
        "median_detect_ms": pickcell::stats::median(&det_ms).unwrap_or(f64::NAN),
        "median_match_ms": pickcell::stats::median(&match_ms).unwrap_or(f64::NAN),
        "median_fit_ms": pickcell::stats::median(&fit_ms).unwrap_or(f64::NAN),
        "model_load_ms": load_ms,
        "render_640x480_median_ms": pickcell::stats::median(&render_ms).unwrap_or(f64::NAN),
        "objects": n_truth,
        "found": h_err.len(),
        "false_positives": fp,
        "centre_err_mean_px": mean(&h_err),
        "centre_err_max_px": maxf(&h_err),
        "minmax_err_mean_px": mean(&mm_err),
        "minmax_err_max_px": maxf(&mm_err),
    });
    if a.json {
        println!("{summary}");
    } else {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(ExitCode::SUCCESS)
}
