//! `pickcell dataset generate|targets`, `pickcell eval` and
//! `pickcell bench-unet`: the U-Net localizer's datasets, the paper's
//! evaluation and the per-frame bench. Bodies only; the work is in
//! `pickcell::vision::{dataset, eval, unet}`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use pickcell::config::{CellConfig, LocalizerKind};
#[cfg(feature = "sim")]
use pickcell::sim::camera::Surface;
#[cfg(feature = "sim")]
use pickcell::sim::scenes::{GenerateOptions, generate_sim};
use pickcell::vision::dataset::{
    DATASET_FORMAT, Dataset, DatasetIndex, FrameEntry, FrameLabel, dataset_classes,
    labelme_objects, scale_object, write_json,
};
use pickcell::vision::eval::{Evaluator, Predicted, Truth};
use pickcell::vision::refine::PoseRefiner;
use pickcell::vision::sift::{SiftLocalizer, SiftOptions, load_database};
use pickcell::vision::source::{read_bgr, read_rgb};
use pickcell::vision::targets::{TargetCase, TargetSpec};
use pickcell::vision::unet::{ChannelOrder, UnetLocalizer, UnetOptions, resample_to_chw};
use pickcell::vision::{Frame, Localizer, Method};

use super::num;

#[derive(Subcommand, Debug)]
pub enum DatasetCmd {
    /// Generate a U-Net dataset from the simulated camera (images, labels, targets)
    #[cfg(feature = "sim")]
    Generate(GenerateArgs),
    /// Render target images from labels; optionally import labelme point annotations first
    Targets(TargetsArgs),
}

#[cfg(feature = "sim")]
#[derive(Args, Debug)]
pub struct GenerateArgs {
    /// output folder
    #[arg(long)]
    out: PathBuf,
    /// number of frames
    #[arg(long, allow_negative_numbers = true, value_parser = num::positive_count)]
    count: usize,
    /// seed of scenes, lighting and noise
    #[arg(long, allow_negative_numbers = true, value_parser = num::seed)]
    seed: u64,
    /// target case (1: big and small circle at the ends; 2: big at the centre)
    #[arg(long, default_value_t = 2, allow_negative_numbers = true, value_parser = clap::value_parser!(u32).range(1..=2))]
    case: u32,
    /// stored image side (px)
    #[arg(long, default_value_t = 288, allow_negative_numbers = true, value_parser = num::side_px)]
    size: u32,
    /// folder of pictures used as table surfaces (instead of the procedural ones)
    #[arg(long)]
    backgrounds: Option<PathBuf>,
    /// procedural surfaces to use, comma-separated (default: all six)
    #[arg(long, value_delimiter = ',')]
    surfaces: Vec<String>,
    /// classes that may appear, comma-separated names (default: the first four, the U-Net paper's)
    #[arg(long, value_delimiter = ',')]
    classes: Vec<String>,
    /// at most this many objects a frame
    #[arg(long, default_value_t = 4, allow_negative_numbers = true, value_parser = num::count)]
    max_objects: usize,
    /// seed of the true simulated camera
    #[arg(long, default_value_t = 1, allow_negative_numbers = true, value_parser = num::seed)]
    camera_seed: u64,
    /// draw the arm at its home pose
    #[arg(long)]
    arm: bool,
    /// also keep the full-resolution camera frames (frames/*.png; for `eval --localizer sift`)
    #[arg(long)]
    keep_frames: bool,
    /// at most this many things that are not parts (coins, paper, tape, screws, cables) a frame
    #[arg(long, default_value_t = 0, allow_negative_numbers = true, value_parser = num::count)]
    distractors: usize,
    /// the training variations (training/README.md): light and camera
    /// (colour temperature, exposure, gradients, highlights, noise, blur,
    /// JPEG), parts a little unlike each other, the surface moved, parts
    /// over parts and clutter over parts (visible share in the labels),
    /// the arm in view with its shadow, and frames with no part (it places
    /// the arm itself, so not with --arm)
    #[arg(long, conflicts_with = "arm")]
    vary: bool,
    /// each frame's table recoloured (channels swapped, greyed or more
    /// saturated, sometimes inverted tones; parts and clutter as they are),
    /// so that one picture stands for tables of other colours
    #[arg(long)]
    recolour_tables: bool,
    /// big circle radius (px of the stored image)
    #[arg(long, default_value_t = 6.0, allow_negative_numbers = true, value_parser = num::positive)]
    big_radius: f64,
    /// small circle radius (px)
    #[arg(long, default_value_t = 3.5, allow_negative_numbers = true, value_parser = num::positive)]
    small_radius: f64,
    /// end circles at this fraction of the centre-to-end distance
    #[arg(long, default_value_t = 0.65, allow_negative_numbers = true, value_parser = num::fraction)]
    end_fraction: f64,
}

#[derive(Args, Debug)]
pub struct TargetsArgs {
    /// dataset folder (with dataset.json; created by --from-labelme)
    #[arg(long)]
    dataset: PathBuf,
    /// target case to render
    #[arg(long, default_value_t = 2, allow_negative_numbers = true, value_parser = clap::value_parser!(u32).range(1..=2))]
    case: u32,
    /// import labelme point annotations (*.json beside their images) from this folder first
    #[arg(long)]
    from_labelme: Option<PathBuf>,
    /// image side for imported photos (px)
    #[arg(long, default_value_t = 288, allow_negative_numbers = true, value_parser = num::side_px)]
    size: u32,
    /// circle geometry for imported photos: big radius, small radius (px), end fraction
    #[arg(long, num_args = 3, value_names = ["BIG", "SMALL", "FRACTION"], default_values_t = [6.0, 3.5, 0.65], allow_negative_numbers = true, value_parser = num::positive)]
    circles: Vec<f64>,
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// labelled dataset folder
    #[arg(long)]
    dataset: PathBuf,
    /// which localizer
    #[arg(long, value_enum, default_value_t = LocalizerKind::Unet)]
    localizer: LocalizerKind,
    /// print the report as JSON
    #[arg(long)]
    json: bool,
    /// U-Net model (default: config `localizer.unet_model`)
    #[arg(long)]
    model: Option<PathBuf>,
    /// its description (default: the model path with .toml)
    #[arg(long)]
    meta: Option<PathBuf>,
    /// evaluate only the first N frames
    #[arg(long, allow_negative_numbers = true, value_parser = num::positive_count)]
    limit: Option<usize>,
    /// write the network's output images here (U-Net)
    #[arg(long)]
    save_outputs: Option<PathBuf>,
    /// U-Net: refine each detection by aligning its class snapshot
    /// (`localizer.sift_models`) on the full camera frame, undistorted by
    /// `camera.calibration`; needs a dataset made with --keep-frames
    #[arg(long)]
    refine: bool,
    /// print each part at least half visible that was missed and each false
    /// detection, one line each (to stderr with --json)
    #[arg(long)]
    misses: bool,
}

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// dataset whose images are the frames
    #[arg(long)]
    dataset: PathBuf,
    /// frames to time (the dataset is cycled)
    #[arg(long, default_value_t = 200, allow_negative_numbers = true, value_parser = num::positive_count)]
    frames: usize,
    /// U-Net model (default: config `localizer.unet_model`)
    #[arg(long)]
    model: Option<PathBuf>,
    /// print JSON
    #[arg(long)]
    json: bool,
    /// time the whole cell path instead: the full camera frames (a dataset
    /// made with --keep-frames) and the refinement of every detection
    #[arg(long)]
    refine: bool,
}

fn parse_case(n: u32) -> Result<TargetCase> {
    TargetCase::from_number(n).with_context(|| format!("--case {n}: must be 1 or 2"))
}

#[cfg(feature = "sim")]
fn class_indices(cfg: &CellConfig, names: &[String]) -> Result<Vec<usize>> {
    if names.is_empty() {
        return Ok((0..cfg.classes.len().min(4)).collect());
    }
    names
        .iter()
        .map(|n| {
            cfg.classes
                .iter()
                .position(|c| &c.name == n)
                .with_context(|| {
                    format!(
                        "--classes: `{n}` is not a class of {} ({})",
                        cfg.source.display(),
                        cfg.classes
                            .iter()
                            .map(|c| c.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                })
        })
        .collect()
}

#[cfg(feature = "sim")]
fn pictures_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("--backgrounds {}", dir.display()))? {
        let p = e?.path();
        let ext = p
            .extension()
            .and_then(|x| x.to_str())
            .map(|x| x.to_ascii_lowercase());
        if matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
            // refuse a picture over the size limit now, not frames later
            pickcell::vision::picture::check_picture(&p).context("--backgrounds")?;
            out.push(p);
        }
    }
    out.sort();
    if out.is_empty() {
        bail!("--backgrounds {}: no .png or .jpg pictures", dir.display());
    }
    Ok(out)
}

fn progress(n: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(n as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({eta} left)")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

pub fn dataset_cmd(cmd: DatasetCmd, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = super::load_config(config)?;
    match cmd {
        #[cfg(feature = "sim")]
        DatasetCmd::Generate(a) => generate(a, &cfg),
        DatasetCmd::Targets(a) => targets(a, &cfg),
    }
}

#[cfg(feature = "sim")]
fn generate(a: GenerateArgs, cfg: &CellConfig) -> Result<ExitCode> {
    let surfaces = if let Some(dir) = &a.backgrounds {
        pictures_in(dir)?
            .into_iter()
            .map(Surface::Picture)
            .collect()
    } else if a.surfaces.is_empty() {
        Surface::PROCEDURAL.to_vec()
    } else {
        a.surfaces
            .iter()
            .map(|s| {
                Surface::from_name(s).with_context(|| {
                    format!(
                        "--surfaces: unknown surface `{s}` (plastic-plate, anti-slip-grey, \
                         anti-slip-green, wooden-slats, old-desk, carpet)"
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?
    };
    let opts = GenerateOptions {
        out: a.out.clone(),
        count: a.count,
        seed: a.seed,
        case: parse_case(a.case)?,
        size: a.size,
        target: TargetSpec {
            case: parse_case(a.case)?,
            big_radius_px: a.big_radius,
            small_radius_px: a.small_radius,
            end_fraction: a.end_fraction,
        },
        surfaces,
        classes: class_indices(cfg, &a.classes)?,
        max_objects: a.max_objects,
        camera_seed: a.camera_seed,
        arm: a.arm,
        keep_frames: a.keep_frames,
        distractors: a.distractors,
        vary: a.vary,
        recolour_tables: a.recolour_tables,
    };
    let bar = progress(a.count, "dataset generate");
    let index = generate_sim(cfg, &opts, &mut |n| bar.set_position(n as u64))?;
    bar.finish();
    println!(
        "wrote {} frames ({}x{} px, case {}) to {}",
        index.frames.len(),
        index.size,
        index.size,
        a.case,
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn targets(a: TargetsArgs, cfg: &CellConfig) -> Result<ExitCode> {
    let case = parse_case(a.case)?;
    if a.circles.get(2).is_some_and(|f| *f > 1.0) {
        bail!(
            "--circles: FRACTION {} must be at most 1 (of the centre-to-end distance)",
            a.circles[2]
        );
    }
    if let Some(src) = &a.from_labelme {
        import_labelme(src, &a, cfg)?;
    }
    let ds = Dataset::open(&a.dataset)?;
    let n = ds.render_targets(case)?;
    println!(
        "rendered {n} case-{} targets into {}",
        a.case,
        a.dataset
            .join(pickcell::vision::dataset::targets_dir_name(case))
            .display()
    );
    Ok(ExitCode::SUCCESS)
}

fn import_labelme(src: &Path, a: &TargetsArgs, cfg: &CellConfig) -> Result<()> {
    let classes = dataset_classes(cfg);
    let mut files: Vec<PathBuf> = std::fs::read_dir(src)
        .with_context(|| format!("--from-labelme {}", src.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("--from-labelme {}: no labelme .json files", src.display());
    }
    for sub in ["images", "labels"] {
        std::fs::create_dir_all(a.dataset.join(sub))
            .with_context(|| format!("{}", a.dataset.join(sub).display()))?;
    }
    let mut frames = Vec::new();
    for (i, f) in files.iter().enumerate() {
        let (img_name, objects) = labelme_objects(f, &classes)?;
        let img_path = f.parent().unwrap_or(Path::new(".")).join(&img_name);
        let img = read_rgb(&img_path).with_context(|| format!("imagePath of {}", f.display()))?;
        let (w, h) = (img.width(), img.height());
        let chw = resample_to_chw(
            img.as_raw(),
            w as usize,
            h as usize,
            ChannelOrder::Rgb,
            a.size as usize,
            a.size as usize,
        )?;
        let out = pickcell::vision::targets::ChwImage {
            width: a.size as usize,
            height: a.size as usize,
            data: chw,
        };
        let stem = format!("{i:06}");
        let label = FrameLabel {
            image: format!("images/{stem}.png"),
            width: a.size,
            height: a.size,
            objects: objects
                .iter()
                .map(|o| scale_object(o, [w, h], [a.size, a.size]))
                .collect(),
        };
        let p = a.dataset.join(&label.image);
        out.to_rgb8()
            .save(&p)
            .with_context(|| format!("{}", p.display()))?;
        let label_rel = format!("labels/{stem}.json");
        write_json(&a.dataset.join(&label_rel), &label)?;
        frames.push(FrameEntry {
            image: label.image,
            label: label_rel,
            frame: None,
        });
    }
    let c = &a.circles;
    let index = DatasetIndex {
        format: DATASET_FORMAT.into(),
        source: "photos".into(),
        size: a.size,
        seed: None,
        backgrounds: vec![],
        classes,
        target: TargetSpec {
            case: parse_case(a.case)?,
            big_radius_px: c.first().copied().unwrap_or(6.0),
            small_radius_px: c.get(1).copied().unwrap_or(3.5),
            end_fraction: c.get(2).copied().unwrap_or(0.65),
        },
        frames,
        command: None,
    };
    write_json(&a.dataset.join("dataset.json"), &index)?;
    println!(
        "imported {} labelme files from {} into {}",
        files.len(),
        src.display(),
        a.dataset.display()
    );
    Ok(())
}

fn unet_options(cfg: &CellConfig, model: Option<PathBuf>, meta: Option<PathBuf>) -> UnetOptions {
    let mut o = UnetOptions::from_config(&cfg.localizer);
    if let Some(m) = model {
        o.model = m;
    }
    o.meta = meta;
    o
}

fn truths(ds: &Dataset, label: &FrameLabel) -> Vec<Truth> {
    label
        .objects
        .iter()
        .map(|o| Truth {
            class: o.class.clone(),
            center_px: o.center_px,
            angle_deg: o.angle_deg,
            symmetry_deg: ds
                .class_index(&o.class)
                .map(|i| ds.index.classes[i].symmetry_deg)
                .unwrap_or(360.0),
            visible: o.visible.unwrap_or(1.0),
        })
        .collect()
}

pub fn eval(a: EvalArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = super::load_config(config)?;
    let ds = Dataset::open(&a.dataset)?;
    let n = a.limit.unwrap_or(usize::MAX).min(ds.index.frames.len());
    let mut ev = Evaluator::new();
    let mut judge =
        |bar: &ProgressBar, entry: &FrameEntry, label: &FrameLabel, preds: &[Predicted]| {
            judge_frame(&mut ev, &a, bar, &entry.image, &truths(&ds, label), preds)
        };
    let mut refine_counts = None;
    if let Some(dir) = &a.save_outputs {
        std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    }
    if a.localizer != LocalizerKind::Unet && (a.refine || a.save_outputs.is_some()) {
        bail!(
            "--refine and --save-outputs are U-Net settings; they do not go with --localizer sift"
        );
    }
    match a.localizer {
        LocalizerKind::Unet if a.refine => {
            let mut loc = UnetLocalizer::new(&unet_options(&cfg, a.model.clone(), a.meta.clone()))?;
            let r = PoseRefiner::from_config(&cfg, &loc.refine_classes())?;
            loc.set_refiner(Some(r));
            let bar = progress(n, "eval unet+refine");
            if a.json {
                bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
            }
            for (i, entry) in ds.index.frames.iter().take(n).enumerate() {
                let Some(fp) = entry.frame.as_deref() else {
                    bail!(
                        "{}: frame {} has no full camera frame; --refine needs a dataset made with --keep-frames",
                        a.dataset.display(),
                        entry.image
                    );
                };
                let label = ds.label(entry)?;
                if let Some(dir) = &a.save_outputs {
                    save_output(
                        &mut loc,
                        &ds.image(entry)?,
                        &dir.join(format!("{i:06}.png")),
                    )?;
                }
                let preds = locate_on_frame(&mut loc, &ds.dir.join(fp), i, &label)?;
                judge(&bar, entry, &label, &preds);
                bar.inc(1);
            }
            bar.finish_and_clear();
            refine_counts = Some(loc.refine_counts());
        }
        LocalizerKind::Unet => {
            let mut loc = UnetLocalizer::new(&unet_options(&cfg, a.model.clone(), a.meta.clone()))?;
            let bar = progress(n, "eval unet");
            if a.json {
                bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
            }
            for (i, entry) in ds.index.frames.iter().take(n).enumerate() {
                let label = ds.label(entry)?;
                let img = ds.image(entry)?;
                let found = loc.locate_pixels(
                    img.as_raw(),
                    img.width() as usize,
                    img.height() as usize,
                    ChannelOrder::Rgb,
                )?;
                if let Some(dir) = &a.save_outputs {
                    save_output(&mut loc, &img, &dir.join(format!("{i:06}.png")))?;
                }
                let preds: Vec<Predicted> = found
                    .iter()
                    .filter_map(|o| {
                        Some(Predicted {
                            class: loc.meta().classes.get(o.class)?.name.clone(),
                            center_px: o.center_px,
                            angle_deg: o.angle_deg,
                            refined: false,
                        })
                    })
                    .collect();
                judge(&bar, entry, &label, &preds);
                bar.inc(1);
            }
            bar.finish_and_clear();
        }
        LocalizerKind::Sift => {
            let names: Vec<String> = ds.class_names();
            let opts = SiftOptions::from_config(&cfg);
            let models = load_database(&cfg.localizer.sift_models, &names, &opts)?;
            let mut loc = SiftLocalizer::new(models, opts)?;
            let bar = progress(n, "eval sift");
            if a.json {
                bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
            }
            for (i, entry) in ds.index.frames.iter().take(n).enumerate() {
                let label = ds.label(entry)?;
                // SIFT runs on the full camera frame when the dataset kept it
                let path = ds.dir.join(entry.frame.as_deref().unwrap_or(&entry.image));
                let preds = locate_on_frame(&mut loc, &path, i, &label)?;
                judge(&bar, entry, &label, &preds);
                bar.inc(1);
            }
            bar.finish_and_clear();
        }
    }
    let r = ev.report();
    if a.json {
        let mut v = serde_json::to_value(&r)?;
        if let (Some(c), Some(m)) = (refine_counts, v.as_object_mut()) {
            m.insert("refine".into(), serde_json::to_value(c)?);
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        if let Some(c) = refine_counts {
            println!(
                "refined {} detections ({} from one end of the snapshot); kept the circles' \
                 pose for {} (no convergence {}, low correlation {}, moved too far {}, no \
                 snapshot {}); rejected {} that did not look like their part",
                c.refined,
                c.refined_from_end,
                c.no_convergence + c.low_correlation + c.moved + c.unknown_class,
                c.no_convergence,
                c.low_correlation,
                c.moved,
                c.unknown_class,
                c.rejected
            );
        }
        println!(
            "{} frames, {} objects, {} detections, {} correct (centre within 2 px, right class)",
            r.frames, r.objects, r.detections, r.correct
        );
        if refine_counts.is_some() && r.correct > 0 {
            println!(
                "refined {} of the {} correct detections ({:.1} %)",
                r.correct_refined,
                r.correct,
                100.0 * r.correct_refined as f64 / r.correct as f64
            );
        }
        println!(
            "precision {:.2} %  recall {:.2} %  (macro over classes)",
            100.0 * r.precision,
            100.0 * r.recall
        );
        let f = |x: Option<f64>, d: usize| x.map_or("-".to_string(), |v| format!("{v:.d$}"));
        println!(
            "mean angle error {} deg (max {}), mean centre error {} px (max {})",
            f(r.mean_angle_err_deg, 3),
            f(r.max_angle_err_deg, 2),
            f(r.mean_center_err_px, 3),
            f(r.max_center_err_px, 2)
        );
        println!("class            objects  found  precision  recall  angle deg  centre px");
        for (name, c) in &r.per_class {
            println!(
                "{name:<16} {:>7} {:>6}  {:>9}  {:>6}  {:>9}  {:>9}",
                c.objects,
                c.detections,
                c.precision
                    .map_or("-".into(), |v| format!("{:.2}%", 100.0 * v)),
                c.recall
                    .map_or("-".into(), |v| format!("{:.2}%", 100.0 * v)),
                f(c.mean_angle_err_deg, 3),
                f(c.mean_center_err_px, 3)
            );
        }
        if !r.by_visible.is_empty() {
            println!(
                "{} parts under {:.0} % visible left out of the figures above; recall by visible share:",
                r.hidden_objects,
                100.0 * pickcell::vision::eval::MIN_VISIBLE
            );
            for b in &r.by_visible {
                println!(
                    "  {:>3.0}-{:<3.0} %  {:>5} parts  {:>5} found  {}",
                    100.0 * b.from,
                    100.0 * b.to,
                    b.objects,
                    b.found,
                    if b.objects > 0 {
                        format!("{:.2} %", 100.0 * b.found as f64 / b.objects as f64)
                    } else {
                        "-".into()
                    }
                );
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Adds one frame to `ev`; with `--misses`, prints its missed parts (and the
/// nearest detection, if one is within 10 px) and its false detections.
fn judge_frame(
    ev: &mut Evaluator,
    a: &EvalArgs,
    bar: &ProgressBar,
    image: &str,
    truths: &[Truth],
    preds: &[Predicted],
) {
    let out = ev.add_frame(truths, preds);
    if !a.misses {
        return;
    }
    let dist = |p: &Predicted, c: [f64; 2]| (p.center_px[0] - c[0]).hypot(p.center_px[1] - c[1]);
    let mut lines = Vec::new();
    for &ti in &out.missed {
        let t = &truths[ti];
        let near = preds
            .iter()
            .map(|p| (dist(p, t.center_px), p))
            .filter(|(d, _)| *d <= 10.0)
            .min_by(|x, y| x.0.total_cmp(&y.0))
            .map(|(d, p)| format!("; nearest detection {} at {d:.1} px", p.class))
            .unwrap_or_default();
        lines.push(format!(
            "{image}: missed {} at ({:.1}, {:.1}) px, {:.0} deg, {:.0} % visible{near}",
            t.class,
            t.center_px[0],
            t.center_px[1],
            t.angle_deg,
            100.0 * t.visible
        ));
    }
    for &pi in &out.false_detections {
        let p = &preds[pi];
        lines.push(format!(
            "{image}: false {} at ({:.1}, {:.1}) px, {:.0} deg{}",
            p.class,
            p.center_px[0],
            p.center_px[1],
            p.angle_deg,
            if p.refined { ", refined" } else { "" }
        ));
    }
    bar.suspend(|| {
        for l in lines {
            if a.json {
                eprintln!("{l}");
            } else {
                println!("{l}");
            }
        }
    });
}

/// Run a localizer on a full camera frame and map its detections to the
/// pixels of the dataset's image (its label's size).
fn locate_on_frame(
    loc: &mut dyn Localizer,
    path: &Path,
    index: usize,
    label: &FrameLabel,
) -> Result<Vec<Predicted>> {
    let mat = read_bgr(path)?;
    let frame = Frame::new(mat, index as u64, 0.0, path.display().to_string())?;
    let (fw, fh) = (f64::from(frame.width_px()), f64::from(frame.height_px()));
    let (sx, sy) = (f64::from(label.width) / fw, f64::from(label.height) / fh);
    let dets = loc.locate(&frame)?;
    Ok(dets
        .iter()
        .map(|d| {
            let c = [
                (d.center_px[0] + 0.5) * sx - 0.5,
                (d.center_px[1] + 0.5) * sy - 0.5,
            ];
            // the angle of the axis direction after the same anisotropic scaling
            let (s, co) = d.angle_deg.to_radians().sin_cos();
            Predicted {
                class: d.class.clone(),
                center_px: c,
                angle_deg: (s * sy).atan2(co * sx).to_degrees(),
                refined: d.method == Method::UnetRefined,
            }
        })
        .collect())
}

fn save_output(loc: &mut UnetLocalizer, img: &image::RgbImage, path: &Path) -> Result<()> {
    let (w, h) = (loc.meta().input_width, loc.meta().input_height);
    let mut input = resample_to_chw(
        img.as_raw(),
        img.width() as usize,
        img.height() as usize,
        ChannelOrder::Rgb,
        w,
        h,
    )?;
    loc.normalize(&mut input);
    let out = loc.infer(&input)?;
    let chw = pickcell::vision::targets::ChwImage {
        width: w,
        height: h,
        data: out,
    };
    chw.to_rgb8()
        .save(path)
        .with_context(|| format!("{}", path.display()))?;
    Ok(())
}

/// One picture the bench times: packed pixels, and the camera frame when the
/// refinement is timed too.
struct BenchPicture {
    pixels: Vec<u8>,
    width: usize,
    height: usize,
    order: ChannelOrder,
    frame: Option<opencv::core::Mat>,
}

pub fn bench(a: BenchArgs, config: Option<&Path>) -> Result<ExitCode> {
    let cfg = super::load_config(config)?;
    let ds = Dataset::open(&a.dataset)?;
    if ds.index.frames.is_empty() {
        bail!("{}: no frames", a.dataset.display());
    }
    let opts = unet_options(&cfg, a.model.clone(), None);
    let mut loc = UnetLocalizer::new(&opts)?;
    if a.refine {
        let r = PoseRefiner::from_config(&cfg, &loc.refine_classes())?;
        loc.set_refiner(Some(r));
    }
    // the pictures timed: the dataset's images, or with --refine its camera frames
    let mut pictures: Vec<BenchPicture> = Vec::new();
    for e in ds.index.frames.iter().take(a.frames) {
        if a.refine {
            let Some(fp) = e.frame.as_deref() else {
                bail!(
                    "{}: frame {} has no full camera frame; --refine needs a dataset made with --keep-frames",
                    a.dataset.display(),
                    e.image
                );
            };
            let path = ds.dir.join(fp);
            let frame = Frame::new(read_bgr(&path)?, 0, 0.0, path.display().to_string())?;
            let (w, h) = (frame.width_px() as usize, frame.height_px() as usize);
            let bytes = frame.bgr_bytes()?.into_owned();
            pictures.push(BenchPicture {
                pixels: bytes,
                width: w,
                height: h,
                order: ChannelOrder::Bgr,
                frame: Some(frame.image),
            });
        } else {
            let img = ds.image(e)?;
            let (w, h) = (img.width() as usize, img.height() as usize);
            pictures.push(BenchPicture {
                pixels: img.into_raw(),
                width: w,
                height: h,
                order: ChannelOrder::Rgb,
                frame: None,
            });
        }
    }
    // warm-up: the first runs allocate and tune
    for p in pictures.iter().take(5) {
        loc.locate_pixels(&p.pixels, p.width, p.height, p.order)?;
    }
    let (mut total, mut pre, mut infer, mut decode, mut refine) =
        (vec![], vec![], vec![], vec![], vec![]);
    let (mw, mh) = (loc.meta().input_width, loc.meta().input_height);
    for i in 0..a.frames {
        let p = &pictures[i % pictures.len()];
        let t0 = Instant::now();
        let mut input = resample_to_chw(&p.pixels, p.width, p.height, p.order, mw, mh)?;
        loc.normalize(&mut input);
        let t1 = Instant::now();
        let out = loc.infer(&input)?;
        let t2 = Instant::now();
        let found = loc.decode(&out)?;
        let mut objs = loc.to_frame(&found, p.width, p.height);
        let t3 = Instant::now();
        if let Some(m) = &p.frame {
            loc.refine_objects(m, &mut objs)?;
        }
        let t4 = Instant::now();
        std::hint::black_box(objs);
        pre.push((t1 - t0).as_secs_f64() * 1e3);
        infer.push((t2 - t1).as_secs_f64() * 1e3);
        decode.push((t3 - t2).as_secs_f64() * 1e3);
        refine.push((t4 - t3).as_secs_f64() * 1e3);
        total.push((t4 - t0).as_secs_f64() * 1e3);
    }
    let m = pickcell::stats::median(&total).unwrap_or(f64::NAN);
    let res = serde_json::json!({
        "frames": a.frames,
        "image_px": [pictures[0].width, pictures[0].height],
        "refine": a.refine,
        "median_refine_ms": pickcell::stats::median(&refine).unwrap_or(f64::NAN),
        "refine_counts": loc.refine_counts(),
        "threads": opts.threads,
        "median_ms": m,
        "fps": 1000.0 / m,
        "median_preprocess_ms": pickcell::stats::median(&pre).unwrap_or(f64::NAN),
        "median_inference_ms": pickcell::stats::median(&infer).unwrap_or(f64::NAN),
        "median_decode_ms": pickcell::stats::median(&decode).unwrap_or(f64::NAN),
        "model": opts.model,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&res)?);
    } else {
        println!(
            "rust ort: median {:.2} ms/frame ({:.1} fps) over {} frames: preprocess {:.2} ms, \
             inference {:.2} ms, decode {:.2} ms, refine {:.2} ms ({} threads)",
            m,
            1000.0 / m,
            a.frames,
            res["median_preprocess_ms"].as_f64().unwrap_or(f64::NAN),
            res["median_inference_ms"].as_f64().unwrap_or(f64::NAN),
            res["median_decode_ms"].as_f64().unwrap_or(f64::NAN),
            res["median_refine_ms"].as_f64().unwrap_or(f64::NAN),
            opts.threads
        );
    }
    Ok(ExitCode::SUCCESS)
}
