//! `sim-camera`, `calibrate camera|table`, `sift-model` and `locate`: the
//! vision layer at the command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use serde_json::json;

use opencv::core::MatTraitConst;
use pickcell::config::CellConfig;
use pickcell::vision::Frame;
use pickcell::vision::calibration::{
    self, BoardSpec, CameraCalibration, TableCalibration, TableMap,
};
use pickcell::vision::sift::{SiftLocalizer, SiftModel, SiftOptions};
use pickcell::vision::source::{expand_images, read_bgr, write_image};

use super::load_config;
use super::num;

pub(crate) fn parse_pair(s: &str) -> std::result::Result<[f64; 2], String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != 2 {
        return Err(format!("expected X,Y, got `{s}`"));
    }
    let a = num::finite(parts[0])?;
    let b = num::finite(parts[1])?;
    Ok([a, b])
}

pub(crate) fn parse_board(s: &str, square_mm: f64) -> Result<BoardSpec> {
    Ok(BoardSpec::parse(s, square_mm)?)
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
    #[cfg(feature = "sim")]
    #[command(flatten)]
    pub cam: super::simcamera::SimCameraOpts,
}

#[cfg(feature = "sim")]
pub(crate) use pickcell::sim::scenes::SNAP_H;
#[cfg(feature = "sim")]
/// Snapshot size of the SIFT paper (px).
pub(crate) use pickcell::sim::scenes::SNAP_W;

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
    render_snapshots(&cfg, &classes, &out_dir, &a)
}

/// Snapshots rendered by the simulated camera: exact top views.
#[cfg(feature = "sim")]
fn render_snapshots(
    cfg: &CellConfig,
    classes: &[String],
    out_dir: &Path,
    a: &SiftModelArgs,
) -> Result<ExitCode> {
    let scene_cam = pickcell::sim::camera::TrueCamera::for_cell(cfg, a.cam.camera_seed);
    for name in classes {
        let Some(ci) = cfg.class_index(name) else {
            bail!("--class `{name}`: not a class of {}", cfg.source.display());
        };
        let snap = pickcell::sim::scenes::render_snapshot(cfg, &scene_cam, ci, a.cam.noise)?;
        let p = out_dir.join(format!("{name}.png"));
        write_image(&p, &snap)?;
        // an exact top view, long axis along +u: no axis file
        pickcell::vision::sift::write_snapshot_axis(&p, None, "pickcell sift-model")?;
        println!("{}: {SNAP_W}x{SNAP_H} top view", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Without the simulator there is nothing to render snapshots with.
#[cfg(not(feature = "sim"))]
fn render_snapshots(
    _cfg: &CellConfig,
    _classes: &[String],
    _out_dir: &Path,
    _a: &SiftModelArgs,
) -> Result<ExitCode> {
    bail!(
        "sift-model without --image renders the snapshot with the simulated camera, which this build (no `sim` feature) does not have: give --image PICTURE --rect X,Y,W,H"
    )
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
