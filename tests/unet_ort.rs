//! The U-Net localizer with the committed model (models/unet.onnx) through
//! ONNX Runtime (fetched by scripts/fetch-onnxruntime.sh, which `make test`
//! runs first): clear errors for a missing library or model, and accuracy on
//! fresh simulated frames, both on stored 288x288 dataset images and on full
//! camera frames through the `Localizer` trait (resize there and back).

#![cfg(feature = "sim")]

use std::path::PathBuf;
use std::process::Command;

use pickcell::config::CellConfig;
use pickcell::sim::camera::{SimCamera, Surface};
use pickcell::sim::scenes::{GenerateOptions, generate_sim};
use pickcell::sim::world::{ScatterOptions, World};
use pickcell::vision::calibration::CameraCalibration;
use pickcell::vision::dataset::Dataset;
use pickcell::vision::eval::{Evaluator, Predicted, Truth};
use pickcell::vision::refine::PoseRefiner;
use pickcell::vision::targets::TargetCase;
use pickcell::vision::unet::{ChannelOrder, UnetLocalizer, UnetOptions};
use pickcell::vision::{Frame, Localizer, angle_diff_deg};
use rand::{Rng, SeedableRng};

fn options(cfg: &CellConfig) -> UnetOptions {
    let mut o = UnetOptions::from_config(&cfg.localizer);
    o.model = PathBuf::from("models/unet.onnx");
    o
}

fn tiny_dataset(dir: &std::path::Path, seed: u64, count: usize, keep_frames: bool) -> Dataset {
    let cfg = CellConfig::default_cell().expect("cell");
    let meta = pickcell::vision::unet::UnetMeta::load(std::path::Path::new("models/unet.toml"))
        .expect("models/unet.toml");
    let opts = GenerateOptions {
        out: dir.to_path_buf(),
        count,
        seed,
        case: meta.target.case,
        size: meta.input_width as u32,
        target: meta.target,
        surfaces: Surface::PROCEDURAL.to_vec(),
        classes: vec![0, 1, 2, 3],
        max_objects: 4,
        camera_seed: 1,
        arm: false,
        keep_frames,
        distractors: 0,
        vary: false,
        recolour_tables: false,
    };
    generate_sim(&cfg, &opts, &mut |_| {}).expect("generate");
    Dataset::open(dir).expect("open")
}

/// Run a command that must succeed; its standard output.
fn stdout_of(c: &mut Command) -> Vec<u8> {
    let out = c.output().expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

#[test]
fn missing_library_and_model_are_one_line_naming_path_and_setting() {
    let dir = tempfile::tempdir().expect("tempdir");
    tiny_dataset(dir.path(), 5, 1, false);
    let run = |args: &[&str], env: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_pickcell"));
        c.args(["eval", "--dataset"]).arg(dir.path()).args(args);
        if let Some(p) = env {
            c.env("ORT_DYLIB_PATH", p);
        }
        let out = c.output().expect("run");
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).trim().to_string()
    };
    let e = run(&[], Some("/nonexistent/libonnxruntime.so"));
    assert!(
        e.contains("/nonexistent/libonnxruntime.so") && e.contains("ORT_DYLIB_PATH"),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    let e = run(&["--model", "/nonexistent/net.onnx"], None);
    assert!(
        e.contains("/nonexistent/net.onnx") && e.contains("localizer.unet_model"),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    // refinement needs the full camera frames, which this dataset did not keep
    let e = run(&["--refine"], None);
    assert!(e.contains("--keep-frames"), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
}

/// `pickcell eval --refine` on the same fresh frames as the circles alone:
/// the refinement must improve the angle (docs/unet.md: 0.59 -> 0.05 deg on
/// the test sets) without losing or adding a detection.
#[test]
fn refinement_sharpens_the_angle_in_eval() {
    let dir = tempfile::tempdir().expect("tempdir");
    tiny_dataset(dir.path(), 4242, 8, true);
    let eval = |extra: &[&str]| -> serde_json::Value {
        let out = stdout_of(
            Command::new(env!("CARGO_BIN_EXE_pickcell"))
                .args(["eval", "--json", "--model", "models/unet.onnx", "--dataset"])
                .arg(dir.path())
                .args(extra),
        );
        serde_json::from_slice(&out).expect("json")
    };
    let plain = eval(&[]);
    let refined = eval(&["--refine"]);
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    eprintln!(
        "angle {:.3} -> {:.3} deg, centre {:.3} -> {:.3} px, {}",
        f(&plain, "mean_angle_err_deg"),
        f(&refined, "mean_angle_err_deg"),
        f(&plain, "mean_center_err_px"),
        f(&refined, "mean_center_err_px"),
        refined["refine"]
    );
    assert!(f(&plain, "objects") >= 15.0, "{plain}");
    assert_eq!(plain["correct"], refined["correct"]);
    assert_eq!(plain["detections"], refined["detections"]);
    let n_ref = refined["refine"]["refined"].as_f64().unwrap_or(0.0);
    assert!(n_ref >= 0.9 * f(&refined, "detections"), "{refined}");
    assert!(
        f(&refined, "mean_angle_err_deg") < 0.5 * f(&plain, "mean_angle_err_deg"),
        "{refined}"
    );
    assert!(f(&refined, "mean_angle_err_deg") < 0.15, "{refined}");
    assert!(
        f(&refined, "mean_center_err_px") < f(&plain, "mean_center_err_px"),
        "{refined}"
    );
}

/// `eval --misses` names each part missed and each false detection: a
/// label moved 60 px away from its part is both.
#[test]
fn eval_lists_the_parts_missed_and_the_false_detections() {
    let dir = tempfile::tempdir().expect("tempdir");
    tiny_dataset(dir.path(), 31, 2, false);
    let eval = |extra: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_pickcell"))
            .args([
                "eval",
                "--misses",
                "--model",
                "models/unet.onnx",
                "--dataset",
            ])
            .arg(dir.path())
            .args(extra)
            .output()
            .expect("run");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        (
            String::from_utf8_lossy(&out.stdout).to_string(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let (clean, _) = eval(&[]);
    assert!(
        !clean.contains(": missed") && !clean.contains(": false"),
        "{clean}"
    );
    // move the first part's label of the first frame away from the part
    let path = dir.path().join("labels/000000.json");
    let mut label: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("label")).expect("json");
    let obj = &mut label["objects"][0];
    let class = obj["class"].as_str().expect("class").to_string();
    let u = obj["center_px"][0].as_f64().expect("u");
    let moved = if u > 144.0 { u - 60.0 } else { u + 60.0 };
    obj["center_px"][0] = moved.into();
    std::fs::write(&path, label.to_string()).expect("write label");
    let (text, _) = eval(&[]);
    let missed = format!("images/000000.png: missed {class} at ({moved:.1}, ");
    let false_det = format!("images/000000.png: false {class} at (");
    assert!(text.contains(&missed), "{text}");
    // the part's own detection, where the label was
    assert!(
        text.lines().any(|l| l
            .strip_prefix(&false_det)
            .and_then(|r| r.split(',').next())
            .and_then(|x| x.parse::<f64>().ok())
            .is_some_and(|x| (x - u).abs() < 2.0)),
        "{text}"
    );
    // with --json the list goes to stderr and the report stays JSON
    let (json, err) = eval(&["--json"]);
    let r: serde_json::Value = serde_json::from_str(&json).expect("report is JSON");
    assert!(r["objects"].as_u64().is_some_and(|n| n >= 2), "{r}");
    assert!(err.contains(&missed), "{err}");
}

#[test]
fn committed_model_finds_objects_in_fresh_frames() {
    let cfg = CellConfig::default_cell().expect("cell");
    let mut loc = UnetLocalizer::new(&options(&cfg)).expect("model and library");
    assert_eq!(loc.meta().target.case, TargetCase::Two);
    let dir = tempfile::tempdir().expect("tempdir");
    let ds = tiny_dataset(dir.path(), 777, 12, false);
    let mut ev = Evaluator::new();
    for e in &ds.index.frames {
        let label = ds.label(e).expect("label");
        let img = ds.image(e).expect("image");
        let found = loc
            .locate_pixels(img.as_raw(), 288, 288, ChannelOrder::Rgb)
            .expect("locate");
        let truths: Vec<Truth> = label
            .objects
            .iter()
            .map(|o| Truth {
                class: o.class.clone(),
                center_px: o.center_px,
                angle_deg: o.angle_deg,
                symmetry_deg: 180.0,
                visible: 1.0,
            })
            .collect();
        let preds: Vec<Predicted> = found
            .iter()
            .map(|o| Predicted {
                class: loc.meta().classes[o.class].name.clone(),
                center_px: o.center_px,
                angle_deg: o.angle_deg,
                refined: false,
            })
            .collect();
        ev.add_frame(&truths, &preds);
    }
    let r = ev.report();
    assert!(r.objects >= 12, "{r:?}");
    assert!(r.precision >= 0.9, "precision {r:?}");
    assert!(r.recall >= 0.9, "recall {r:?}");
    assert!(r.mean_center_err_px.expect("matches") < 1.0, "{r:?}");
}

#[test]
fn localizer_trait_maps_full_camera_frames_back() {
    let cfg = CellConfig::default_cell().expect("cell");
    let mut loc = UnetLocalizer::new(&options(&cfg)).expect("model and library");
    let mut cam = SimCamera::for_cell(&cfg, 1).expect("camera");
    cam.options.draw_arm = false;
    cam.set_surface(Surface::OldDesk).expect("surface");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(31);
    let (mut found_ok, mut total) = (0, 0);
    for k in 0..4u64 {
        let world = World::scatter(
            &cfg,
            &ScatterOptions {
                count: 3,
                classes: vec![0, 1, 2, 3],
                ..ScatterOptions::default()
            },
            &mut rng,
        );
        let mat = cam.render(&world, None, 1000 + k).expect("render");
        let frame = Frame::new(mat, k, 0.0, "sim").expect("frame");
        assert_eq!(frame.width_px(), 640);
        let dets = loc.locate(&frame).expect("locate");
        for i in 0..world.objects.len() {
            let (c, a) = cam.true_object_px(&world, i).expect("in view");
            let name = &cfg.classes[world.objects[i].class].name;
            total += 1;
            // 2 px of the 288 px model image, in 640 x 480 frame pixels
            if dets.iter().any(|d| {
                &d.class == name
                    && (d.center_px[0] - c[0]).hypot(d.center_px[1] - c[1]) < 4.5
                    && angle_diff_deg(d.angle_deg, a, 180.0) < 5.0
            }) {
                found_ok += 1;
            }
        }
    }
    assert!(
        found_ok as f64 >= 0.85 * total as f64,
        "{found_ok} of {total} objects found in frame pixels"
    );
}

/// `pickcell locate --localizer unet`: one JSON line per picture, its
/// detections refined (or not, with --no-refine) and annotated pictures.
#[test]
fn locate_cli_runs_the_unet_with_and_without_refinement() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ds = tiny_dataset(dir.path(), 99, 2, true);
    let frames: Vec<std::path::PathBuf> = ds
        .index
        .frames
        .iter()
        .map(|e| ds.dir.join(e.frame.as_deref().expect("frame")))
        .collect();
    let out_png = dir.path().join("seen.png");
    let run = |extra: &[&str]| -> Vec<serde_json::Value> {
        let out = stdout_of(
            Command::new(env!("CARGO_BIN_EXE_pickcell"))
                .args(["locate", "--localizer", "unet", "--json", "--annotate"])
                .arg(&out_png)
                .args(&frames)
                .args(extra),
        );
        String::from_utf8_lossy(&out)
            .lines()
            .map(|l| serde_json::from_str(l).expect("json line"))
            .collect()
    };
    for (extra, method) in [
        (&[][..], "unet-refined"),
        (&["--no-refine"][..], "unet-circles"),
    ] {
        let lines = run(extra);
        assert_eq!(lines.len(), 2);
        for (i, (line, e)) in lines.iter().zip(&ds.index.frames).enumerate() {
            assert!(dir.path().join(format!("seen-{}.png", i + 1)).is_file());
            let label = ds.label(e).expect("label");
            let dets = line["detections"].as_array().expect("detections");
            assert_eq!(dets.len(), label.objects.len(), "{line}");
            for d in dets {
                assert_eq!(d["method"], method, "{d}");
                // each near a labelled object of its class (frame px)
                let c = [
                    d["center_px"][0].as_f64().unwrap_or(f64::NAN),
                    d["center_px"][1].as_f64().unwrap_or(f64::NAN),
                ];
                assert!(
                    label.objects.iter().any(|o| {
                        let u = (o.center_px[0] + 0.5) * 640.0 / 288.0 - 0.5;
                        let v = (o.center_px[1] + 0.5) * 480.0 / 288.0 - 0.5;
                        d["class"] == o.class.as_str() && (c[0] - u).hypot(c[1] - v) < 2.0
                    }),
                    "{d}"
                );
            }
        }
    }
}

/// `frame` with the part at `c` (frame px), angle `a` (deg), covered by
/// flat grey from `from` px along its axis to 45 px, 25 px either side of
/// it (a sheet of card).
fn cover_along(frame: &mut opencv::core::Mat, c: [f64; 2], a: f64, from: f64) {
    cover_strip(frame, c, a, from, 25.0);
}

/// [`cover_along`], `half_width` px either side of the axis.
fn cover_strip(frame: &mut opencv::core::Mat, c: [f64; 2], a: f64, from: f64, half_width: f64) {
    use opencv::core::{Point, Scalar, Vector};
    let (s, co) = a.to_radians().sin_cos();
    let at = |along: f64, across: f64| {
        Point::new(
            (c[0] + along * co + across * s).round() as i32,
            (c[1] - along * s + across * co).round() as i32,
        )
    };
    let far = 45.0f64.copysign(from);
    let poly: Vector<Point> = Vector::from_iter([
        at(from, -half_width),
        at(from, half_width),
        at(far, half_width),
        at(far, -half_width),
    ]);
    opencv::imgproc::fill_convex_poly_def(frame, &poly, Scalar::all(128.0)).expect("fill");
}

/// A frame and its parts: class name, centre (frame px), angle (deg).
type Scene = (opencv::core::Mat, Vec<(String, [f64; 2], f64)>);

/// The shipped U-Net localizer with the refinement, lone circles as given.
fn refined_locator(
    cfg: &CellConfig,
    camera: &CameraCalibration,
    lone: Option<f32>,
) -> UnetLocalizer {
    let mut opts = options(cfg);
    opts.lone_circles = lone;
    let mut loc = UnetLocalizer::new(&opts).expect("model and library");
    let r = PoseRefiner::for_camera(cfg, camera.clone(), &loc.refine_classes()).expect("refiner");
    loc.set_refiner(Some(r));
    loc
}

/// Over `frames`: parts found (class right, within 4.5 px and 5 deg),
/// detections that are no part, parts, and the refinement's counts.
fn found_and_wrong(
    cfg: &CellConfig,
    camera: &CameraCalibration,
    frames: &[Scene],
    lone: Option<f32>,
) -> (usize, usize, usize, pickcell::vision::unet::RefineCounts) {
    let mut loc = refined_locator(cfg, camera, lone);
    let (mut found, mut wrong, mut total) = (0, 0, 0);
    for (k, (mat, truth)) in frames.iter().enumerate() {
        let frame = Frame::new(mat.clone(), k as u64, 0.0, "sim").expect("frame");
        let dets = loc.locate(&frame).expect("locate");
        let near = |name: &str, c: [f64; 2], a: f64, d: &pickcell::vision::Detection| {
            d.class == name
                && (d.center_px[0] - c[0]).hypot(d.center_px[1] - c[1]) < 4.5
                && angle_diff_deg(d.angle_deg, a, 180.0) < 5.0
        };
        total += truth.len();
        found += truth
            .iter()
            .filter(|(n, c, a)| dets.iter().any(|d| near(n, *c, *a, d)))
            .count();
        wrong += dets
            .iter()
            .filter(|d| !truth.iter().any(|(n, c, a)| near(n, *c, *a, d)))
            .count();
    }
    (found, wrong, total, loc.refine_counts())
}

/// The default cell, its camera calibration, and its simulated camera on
/// the old desk without the arm.
fn desk_camera() -> (CellConfig, CameraCalibration, SimCamera) {
    let cfg = CellConfig::default_cell().expect("cell");
    let camera =
        CameraCalibration::load(std::path::Path::new("calibration/camera.toml")).expect("camera");
    let mut cam = SimCamera::for_cell(&cfg, 1).expect("camera");
    cam.options.draw_arm = false;
    cam.set_surface(Surface::OldDesk).expect("surface");
    (cfg, camera, cam)
}

/// With the refinement, `localizer.lone_circles` looks for a part whose
/// other circle the network did not paint (the part's end under card) by
/// its snapshot from the circle it did: it finds parts the pairing alone
/// loses, and adds nothing that is not a part.
#[test]
fn lone_circles_find_parts_with_one_end_hidden_and_nothing_else() {
    let (cfg, camera, cam) = desk_camera();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(41);
    let mut frames = Vec::new();
    for k in 0..6u64 {
        let world = World::scatter(
            &cfg,
            &ScatterOptions {
                count: 2,
                classes: vec![0, 1, 2, 3],
                ..ScatterOptions::default()
            },
            &mut rng,
        );
        let mut mat = cam.render(&world, None, 2000 + k).expect("render");
        let mut truth = Vec::new();
        for i in 0..world.objects.len() {
            let (c, a) = cam.true_object_px(&world, i).expect("in view");
            // the small circle's end (towards the angle) under card
            cover_along(&mut mat, c, a, 5.0);
            truth.push((cfg.classes[world.objects[i].class].name.clone(), c, a));
        }
        frames.push((mat, truth));
    }
    let run = |lone: Option<f32>| found_and_wrong(&cfg, &camera, &frames, lone);
    let (f0, w0, n, _) = run(None);
    let (f1, w1, _, counts) = run(Some(0.6));
    eprintln!(
        "{n} parts with one end hidden: {f0} found ({w0} wrong) by pairs alone, {f1} ({w1} wrong) \
         with lone circles ({} searched, {} found)",
        counts.lone_searched, counts.lone_found
    );
    assert!(counts.lone_searched > 0, "{counts:?}");
    assert!(f1 > f0, "{f1} found with lone circles, {f0} without");
    assert_eq!(w1, 0, "{w1} detections that are no part");
    // an empty table: nothing, whatever the network paints there
    let mut loc = refined_locator(&cfg, &camera, Some(0.6));
    let empty = World { objects: vec![] };
    let frame = Frame::new(
        cam.render(&empty, None, 3000).expect("render"),
        0,
        0.0,
        "sim",
    )
    .expect("frame");
    let dets = loc.locate(&frame).expect("locate");
    assert!(dets.is_empty(), "{dets:?}");
}

/// A part lying across another of another class, its far end under card:
/// the network paints its centre circle on the part below, and the lone
/// search looks for it there (a circle on a part of its own class is
/// that part's). Both parts are found, and nothing else.
#[test]
fn a_part_lying_across_another_is_found_from_its_circle_on_it() {
    use pickcell::sim::world::WorldObject;
    let (cfg, camera, cam) = desk_camera();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(43);
    let mut frames: Vec<Scene> = Vec::new();
    let pairs = [
        (0, 1),
        (1, 2),
        (2, 3),
        (3, 0),
        (0, 2),
        (1, 3),
        (2, 0),
        (3, 1),
    ];
    for (k, &(below, above)) in pairs.iter().enumerate() {
        let (a, b) = (&cfg.classes[below], &cfg.classes[above]);
        let angle: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
        let (x, y) = (rng.gen_range(10.0..20.0), rng.gen_range(8.0..14.0));
        // across the end of the part below that its angle points away from
        let off = -0.7 * a.length_cm / 2.0;
        let world = World {
            objects: vec![
                WorldObject {
                    class: below,
                    x_cm: x,
                    y_cm: y,
                    z_cm: 0.0,
                    angle_rad: angle,
                    held: false,
                },
                WorldObject {
                    class: above,
                    x_cm: x + off * angle.cos(),
                    y_cm: y + off * angle.sin(),
                    z_cm: a.height_cm,
                    angle_rad: angle + std::f64::consts::FRAC_PI_2 + rng.gen_range(-0.3..0.3),
                    held: false,
                },
            ],
        };
        let mut mat = cam.render(&world, None, 4000 + k as u64).expect("render");
        let (ca, aa) = cam.true_object_px(&world, 0).expect("in view");
        let (cb, ab) = cam.true_object_px(&world, 1).expect("in view");
        // the upper part's far end under a card just wider than it
        let px_per_cm = (ca[0] - cb[0]).hypot(ca[1] - cb[1]) / off.abs();
        let half = 0.5 * b.width_cm * px_per_cm + 4.0;
        cover_strip(&mut mat, cb, ab, 5.0, half);
        frames.push((
            mat,
            vec![(a.name.clone(), ca, aa), (b.name.clone(), cb, ab)],
        ));
    }
    let (f0, w0, n, _) = found_and_wrong(&cfg, &camera, &frames, None);
    let (f1, w1, _, counts) = found_and_wrong(&cfg, &camera, &frames, Some(0.6));
    eprintln!(
        "{n} parts, one across another: {f0} found ({w0} wrong) by pairs alone, {f1} ({w1} \
         wrong) with lone circles ({} searched, {} found)",
        counts.lone_searched, counts.lone_found
    );
    // the parts on top, their far end hidden, are the ones to gain
    assert!(
        f1 >= f0 + n / 4,
        "{f1} found with lone circles, {f0} without"
    );
    assert!(f1 * 4 >= n * 3, "{f1} of {n} found");
    // the part below, partly hidden, may keep the network's rougher pose
    // (off by more than the 4.5 px / 5 deg counted as found): the search
    // adds no such detection
    assert!(
        w1 <= w0,
        "{w1} detections off every part with lone circles, {w0} without"
    );
}
