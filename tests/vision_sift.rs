//! The SIFT localizer on real pictures nobody here made (OpenCV's sample data
//! from Debian's `opencv-doc`) and on simulated scenes with known truth.

#![cfg(feature = "sim")]

use std::path::{Path, PathBuf};

use opencv::core::{Mat, MatTraitConst, Scalar, Size};
use opencv::imgproc;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use pickcell::config::CellConfig;
use pickcell::sim::camera::{RenderOptions, SimCamera, Surface, TrueCamera};
use pickcell::sim::world::{ScatterOptions, World};
use pickcell::vision::eval::{SIFT_MATCH_RADIUS_PX, match_in_order};
use pickcell::vision::sift::{SiftLocalizer, SiftModel, SiftOptions, apply_h, load_database};
use pickcell::vision::source::read_bgr;
use pickcell::vision::{Frame, Localizer, VisionError, angle_diff_deg};

const DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

fn data(name: &str) -> PathBuf {
    let p = Path::new(DATA).join(name);
    assert!(
        p.is_file(),
        "{} missing: run scripts/setup.sh (Debian package opencv-doc)",
        p.display()
    );
    p
}

fn box_localizer() -> SiftLocalizer {
    let opts = SiftOptions::default();
    let m = SiftModel::load("box", &data("box.png"), &opts).unwrap();
    SiftLocalizer::new(vec![m], opts).unwrap()
}

/// Sample photos that do not show the box.
const NEGATIVES: [&str; 16] = [
    "baboon.jpg",
    "fruits.jpg",
    "building.jpg",
    "home.jpg",
    "messi5.jpg",
    "graf1.png",
    "aero1.jpg",
    "leuvenA.jpg",
    "starry_night.jpg",
    "HappyFish.jpg",
    "left01.jpg",
    "right05.jpg",
    "smarties.png",
    "orange.jpg",
    "butterfly.jpg",
    "board.jpg",
];

fn h_mat(h: &[[f64; 3]; 3]) -> Mat {
    Mat::from_slice_2d(h).unwrap()
}

/// OpenCV's own test method for feature homography: paste the model with a
/// known random homography onto real photos.
#[test]
fn box_pasted_with_random_homographies_is_found_at_its_true_centre() {
    let model = read_bgr(&data("box.png")).unwrap();
    let (mw, mh) = (model.cols() as f64, model.rows() as f64);
    let backgrounds: Vec<Mat> = NEGATIVES[..10]
        .iter()
        .map(|n| {
            let b = read_bgr(&data(n)).unwrap();
            // at least 640x480 so the box fits at any angle
            let s = (640.0 / b.cols() as f64)
                .max(480.0 / b.rows() as f64)
                .max(1.0);
            let mut r = Mat::default();
            imgproc::resize(&b, &mut r, Size::new(0, 0), s, s, imgproc::INTER_LINEAR).unwrap();
            r
        })
        .collect();
    let mut loc = box_localizer();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut found, mut errs) = (0usize, Vec::new());
    let frames = 100;
    for i in 0..frames {
        let bg = &backgrounds[i % backgrounds.len()];
        let (bw, bh) = (bg.cols() as f64, bg.rows() as f64);
        let angle = rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
        let scale = rng.gen_range(0.55..1.1);
        let (s, c) = angle.sin_cos();
        let (px, py) = (rng.gen_range(-4e-4..4e-4), rng.gen_range(-4e-4..4e-4));
        // rotate and scale about the model centre, then a mild perspective
        let mc = [(mw - 1.0) / 2.0, (mh - 1.0) / 2.0];
        let half = scale * mw.hypot(mh) / 2.0 + 10.0;
        let tx = rng.gen_range(half..(bw - half).max(half + 1.0));
        let ty = rng.gen_range(half..(bh - half).max(half + 1.0));
        let a = [
            [scale * c, -scale * s, 0.0],
            [scale * s, scale * c, 0.0],
            [px, py, 1.0],
        ];
        // H = T(t) * A * T(-mc), with the perspective row normalised at the centre
        let t_mc = [[1.0, 0.0, -mc[0]], [0.0, 1.0, -mc[1]], [0.0, 0.0, 1.0]];
        let mul = |x: &[[f64; 3]; 3], y: &[[f64; 3]; 3]| {
            let mut r = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    r[i][j] = (0..3).map(|k| x[i][k] * y[k][j]).sum();
                }
            }
            r
        };
        let mut h = mul(&a, &t_mc);
        // put the centre at (tx, ty)
        let q = apply_h(&h, mc);
        let shift = [
            [1.0, 0.0, tx - q[0]],
            [0.0, 1.0, ty - q[1]],
            [0.0, 0.0, 1.0],
        ];
        h = mul(&shift, &h);
        let truth = apply_h(&h, mc);
        let hm = h_mat(&h);
        let size = Size::new(bg.cols(), bg.rows());
        let mut warped = Mat::default();
        imgproc::warp_perspective(
            &model,
            &mut warped,
            &hm,
            size,
            imgproc::INTER_LINEAR,
            opencv::core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .unwrap();
        let white = Mat::new_rows_cols_with_default(
            model.rows(),
            model.cols(),
            opencv::core::CV_8UC1,
            Scalar::all(255.0),
        )
        .unwrap();
        let mut mask = Mat::default();
        imgproc::warp_perspective(
            &white,
            &mut mask,
            &hm,
            size,
            imgproc::INTER_NEAREST,
            opencv::core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .unwrap();
        let mut scene = bg.try_clone().unwrap();
        warped.copy_to_masked(&mut scene, &mask).unwrap();
        let frame = Frame::new(scene, i as u64, 0.0, "pasted").unwrap();
        let dets = loc.locate(&frame).unwrap();
        assert!(
            dets.len() <= 1,
            "frame {i}: {} boxes reported, one pasted",
            dets.len()
        );
        if let Some(d) = dets.first() {
            let e = (d.center_px[0] - truth[0]).hypot(d.center_px[1] - truth[1]);
            errs.push(e);
            if e <= 2.0 {
                found += 1;
            }
            let true_angle = pickcell::vision::angle_of_px(
                apply_h(&h, [mc[0] + 10.0, mc[1]])[0] - apply_h(&h, [mc[0] - 10.0, mc[1]])[0],
                apply_h(&h, [mc[0] + 10.0, mc[1]])[1] - apply_h(&h, [mc[0] - 10.0, mc[1]])[1],
            );
            assert!(
                angle_diff_deg(d.angle_deg, true_angle, 360.0) < 2.0,
                "frame {i}: angle {} vs {true_angle}",
                d.angle_deg
            );
        }
    }
    let mean = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
    let max = errs.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "box pasted: found within 2 px in {found}/{frames} frames; centre error mean {mean:.3} px, max {max:.3} px"
    );
    assert!(found >= 95, "found within 2 px in only {found} of {frames}");
}

#[test]
fn box_is_never_found_where_it_is_not() {
    let mut loc = box_localizer();
    for n in NEGATIVES {
        let m = read_bgr(&data(n)).unwrap();
        let frame = Frame::new(m, 0, 0.0, n).unwrap();
        let dets = loc.locate(&frame).unwrap();
        assert!(
            dets.is_empty(),
            "{n}: box reported where there is none: {dets:?}"
        );
    }
}

#[test]
fn box_is_found_in_box_in_scene() {
    let mut loc = box_localizer();
    let m = read_bgr(&data("box_in_scene.png")).unwrap();
    let hits = loc.locate_detailed(&m).unwrap();
    assert_eq!(hits.len(), 1, "{hits:?}");
    let d = &hits[0].detection;
    // the box lies left of centre in that photo (no ground truth: a loose check)
    assert!(d.center_px[0] > 100.0 && d.center_px[0] < 300.0, "{d:?}");
    assert!(d.center_px[1] > 150.0 && d.center_px[1] < 300.0, "{d:?}");
    assert!(d.inliers.unwrap_or(0) >= 30, "{d:?}");
}

#[test]
fn missing_model_names_file_and_setting() {
    let opts = SiftOptions::default();
    let dir = tempfile::tempdir().unwrap();
    let err = load_database(dir.path(), &["battery".to_string()], &opts).unwrap_err();
    match &err {
        VisionError::Model { name, path, reason } => {
            assert_eq!(name, "battery");
            assert!(path.ends_with("battery.png"));
            assert!(reason.contains("localizer.sift_models"), "{reason}");
        }
        e => panic!("wrong error {e}"),
    }
    // a snapshot without texture is refused
    let flat = Mat::new_rows_cols_with_default(240, 320, opencv::core::CV_8UC3, Scalar::all(90.0))
        .unwrap();
    assert!(matches!(
        SiftModel::from_image("flat", &flat, Path::new("flat.png"), &opts),
        Err(VisionError::Model { .. })
    ));
}

struct SceneStats {
    truth: usize,
    matched: usize,
    false_pos: usize,
    h_err: Vec<f64>,
    mm_err: Vec<f64>,
    angle_err: Vec<f64>,
}

fn run_scenes(
    cfg: &CellConfig,
    cam: &SimCamera,
    loc: &mut SiftLocalizer,
    scenes: std::ops::Range<u64>,
    per_scene: usize,
) -> SceneStats {
    let mut st = SceneStats {
        truth: 0,
        matched: 0,
        false_pos: 0,
        h_err: Vec::new(),
        mm_err: Vec::new(),
        angle_err: Vec::new(),
    };
    for seed in scenes {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let world = World::scatter(
            cfg,
            &ScatterOptions {
                count: per_scene,
                ..ScatterOptions::default()
            },
            &mut rng,
        );
        let img = cam.render(&world, None, seed).unwrap();
        let frame = Frame::new(img, seed, 0.0, "sim").unwrap();
        let dets = loc.locate(&frame).unwrap();
        let truth: Vec<(String, [f64; 2], f64)> = (0..world.objects.len())
            .map(|i| {
                let (c, a) = cam.true_object_px(&world, i).unwrap();
                (cfg.classes[world.objects[i].class].name.clone(), c, a)
            })
            .collect();
        st.truth += truth.len();
        let found: Vec<(&str, [f64; 2])> = dets
            .iter()
            .map(|d| (d.class.as_str(), d.center_px))
            .collect();
        let objects: Vec<(&str, [f64; 2])> = truth.iter().map(|t| (t.0.as_str(), t.1)).collect();
        for (d, m) in dets
            .iter()
            .zip(match_in_order(&found, &objects, SIFT_MATCH_RADIUS_PX))
        {
            let Some(i) = m else {
                st.false_pos += 1;
                continue;
            };
            st.matched += 1;
            st.h_err
                .push((truth[i].1[0] - d.center_px[0]).hypot(truth[i].1[1] - d.center_px[1]));
            let m = d.center_minmax_px.unwrap();
            st.mm_err
                .push((truth[i].1[0] - m[0]).hypot(truth[i].1[1] - m[1]));
            st.angle_err
                .push(angle_diff_deg(d.angle_deg, truth[i].2, 180.0));
        }
    }
    st
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}
fn max(v: &[f64]) -> f64 {
    v.iter().cloned().fold(0.0, f64::max)
}

/// Simulated scenes with known truth, the shipped snapshots as the database.
#[test]
fn sift_on_simulated_scenes_meets_the_centre_error_targets() {
    let cfg = CellConfig::default_cell().unwrap();
    let surfaces = Surface::PROCEDURAL;
    let opts = SiftOptions::from_config(&cfg);
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let names: Vec<String> = cfg.classes.iter().map(|c| c.name.clone()).collect();
    let models = load_database(&root.join("models/sift"), &names, &opts).unwrap();
    let mut loc = SiftLocalizer::new(models, opts).unwrap();
    let mut all = SceneStats {
        truth: 0,
        matched: 0,
        false_pos: 0,
        h_err: Vec::new(),
        mm_err: Vec::new(),
        angle_err: Vec::new(),
    };
    // 30 scenes of 6 objects, five per surface
    for (k, surface) in surfaces.iter().enumerate() {
        let cam = SimCamera::new(
            &cfg,
            TrueCamera::for_cell(&cfg, 1),
            RenderOptions {
                surface: surface.clone(),
                ..RenderOptions::default()
            },
        )
        .unwrap();
        let base = 100 + 5 * k as u64;
        let st = run_scenes(&cfg, &cam, &mut loc, base..base + 5, 6);
        eprintln!(
            "{:<16} truth {:3} found {:3} false {:2}  homography centre mean {:.3} max {:.3} px | min/max centre mean {:.3} max {:.3} px",
            surface.name(),
            st.truth,
            st.matched,
            st.false_pos,
            mean(&st.h_err),
            max(&st.h_err),
            mean(&st.mm_err),
            max(&st.mm_err)
        );
        all.truth += st.truth;
        all.matched += st.matched;
        all.false_pos += st.false_pos;
        all.h_err.extend(st.h_err);
        all.mm_err.extend(st.mm_err);
        all.angle_err.extend(st.angle_err);
    }
    eprintln!(
        "ALL: {} objects, {} found ({:.1} %), {} false; centre error (homography) mean {:.3} px max {:.3} px; (SIFT paper min/max) mean {:.3} px max {:.3} px; angle error mean {:.3} deg max {:.3} deg",
        all.truth,
        all.matched,
        100.0 * all.matched as f64 / all.truth as f64,
        all.false_pos,
        mean(&all.h_err),
        max(&all.h_err),
        mean(&all.mm_err),
        max(&all.mm_err),
        mean(&all.angle_err),
        max(&all.angle_err)
    );
    assert!(all.matched >= 100, "only {} objects found", all.matched);
    assert!(mean(&all.h_err) <= 1.0, "mean {}", mean(&all.h_err));
    assert!(max(&all.h_err) <= 3.0, "max {}", max(&all.h_err));
    assert_eq!(all.false_pos, 0, "false detections");
    assert!(
        mean(&all.angle_err) <= 0.5,
        "angle mean {}",
        mean(&all.angle_err)
    );
    assert!(
        max(&all.angle_err) <= 3.0,
        "angle max {}",
        max(&all.angle_err)
    );
}

/// A snapshot's axis file turns the angle SIFT reports by its axis: the box
/// in `box_in_scene.png`, once with the `+u` convention and once with the
/// snapshot's axis recorded at 12 degrees.
#[test]
fn the_snapshot_axis_file_turns_the_reported_angle() {
    use pickcell::vision::sift::{read_snapshot_axis, write_snapshot_axis};
    let dir = tempfile::tempdir().unwrap();
    let snap = dir.path().join("box.png");
    std::fs::copy(data("box.png"), &snap).unwrap();
    let scene = read_bgr(&data("box_in_scene.png")).unwrap();
    let angle = |expect_axis: Option<f64>| {
        assert_eq!(read_snapshot_axis(&snap).unwrap(), expect_axis);
        let opts = SiftOptions::default();
        let m = SiftModel::load("box", &snap, &opts).unwrap();
        let mut loc = SiftLocalizer::new(vec![m], opts).unwrap();
        let hits = loc.locate_detailed(&scene).unwrap();
        assert_eq!(hits.len(), 1, "{hits:?}");
        hits[0].detection.angle_deg
    };
    let plain = angle(None);
    write_snapshot_axis(&snap, Some(12.0), "test").unwrap();
    let turned = angle(Some(12.0));
    // the homography is not a pure rotation, so the turn is near, not exactly, 12
    let d = angle_diff_deg(turned, plain + 12.0, 360.0);
    assert!(d < 2.0, "plain {plain}, with axis 12: {turned}");
    // writing "no axis" removes the file; a bad file is an error naming it
    write_snapshot_axis(&snap, None, "test").unwrap();
    assert!(!snap.with_extension("toml").exists());
    std::fs::write(snap.with_extension("toml"), "axis_deg = 400\n").unwrap();
    match read_snapshot_axis(&snap) {
        Err(VisionError::Calibration { file, key, .. }) => {
            assert!(file.ends_with("box.toml"));
            assert_eq!(key, "axis_deg");
        }
        other => panic!("expected an error, got {other:?}"),
    }
}
