//! `sim-camera` and `bench-sift`: pictures from the simulated camera, and
//! the SIFT localizer timed on them (with the `sim` feature only).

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
use pickcell::vision::source::write_image;

use super::load_config;
use super::num;
use pickcell::sim::camera::{
    BoardPose, RenderOptions, SimCamera, Surface, TrueCamera, scatter_clutter,
};
use pickcell::sim::world::{ScatterOptions, World};

use super::vision::{build_sift, parse_board, parse_pair};
use pickcell::vision::eval::{SIFT_MATCH_RADIUS_PX, match_in_order};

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
    /// Things that are not parts (coins, paper, tape, screws, cables) on the table
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = num::count)]
    pub distractors: usize,
}

impl SimCameraOpts {
    pub fn build(&self, cfg: &CellConfig, seed: u64) -> Result<SimCamera> {
        let surface = surface_arg(&self.surface, seed)?;
        let opts = RenderOptions {
            surface,
            lighting_change: !self.steady_light,
            noise_sigma: self.noise,
            blur_sigma_px: self.blur,
            clutter: scatter_clutter(cfg, self.distractors, seed),
            // the arm, where drawn, shadows the table as in the dry run
            arm_shadow: true,
            ..RenderOptions::default()
        };
        Ok(SimCamera::new(
            cfg,
            TrueCamera::for_cell(cfg, self.camera_seed),
            opts,
        )?)
    }
}

/// `--surface SPEC` ([`Surface::parse`]), its error one line that names
/// the flag and what was given.
pub fn surface_arg(spec: &str, seed: u64) -> Result<Surface> {
    Surface::parse(spec, seed).map_err(|e| match e {
        pickcell::vision::VisionError::Setting { reason, .. } => {
            anyhow::anyhow!("--surface {reason}")
        }
        e => anyhow::anyhow!("--surface `{spec}`: {e}"),
    })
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
                match cfg.class_index(name) {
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
    let (mut h, mut mm, mut fp) = (Vec::new(), Vec::new(), 0);
    let found: Vec<(&str, [f64; 2])> = dets
        .iter()
        .map(|d| (d.class.as_str(), d.center_px))
        .collect();
    let objects: Vec<(&str, [f64; 2])> = truth.iter().map(|t| (t.0.as_str(), t.1)).collect();
    let matched = match_in_order(&found, &objects, SIFT_MATCH_RADIUS_PX);
    for (d, m) in dets.iter().zip(matched) {
        let Some(i) = m else {
            fp += 1;
            continue;
        };
        let t = truth[i].1;
        h.push((t[0] - d.center_px[0]).hypot(t[1] - d.center_px[1]));
        if let Some(c) = d.center_minmax_px {
            mm.push((t[0] - c[0]).hypot(t[1] - c[1]));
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
