//! Dataset generation from the simulated camera, end to end without a
//! network: the stored targets, decoded by the circle locator, must give
//! back the labels (right class, centre within a fraction of a pixel, the
//! right angle), for both cases. This pins the geometry shared by the
//! generator, the target renderer, the locator and the evaluation.

#![cfg(feature = "sim")]

use std::process::Command;

use pickcell::config::CellConfig;
use pickcell::sim::camera::Surface;
use pickcell::sim::scenes::{GenerateOptions, generate_sim};
use pickcell::vision::circles::{ChwView, LocatorParams, locate_circles};
use pickcell::vision::dataset::{Dataset, targets_dir_name};
use pickcell::vision::eval::{Evaluator, Predicted, Truth};
use pickcell::vision::targets::{ChwImage, TargetCase, TargetSpec};

fn pair_ranges(ds: &Dataset, spec: &TargetSpec) -> Vec<[f64; 2]> {
    let mut r = vec![[f64::INFINITY, 0.0f64]; ds.index.classes.len()];
    for e in &ds.index.frames {
        for o in ds.label(e).expect("label").objects {
            let k = ds.class_index(&o.class).expect("class");
            let half = (o.end_px[0] - o.center_px[0]).hypot(o.end_px[1] - o.center_px[1]);
            let d = spec.circle_distance(half);
            r[k] = [r[k][0].min(d), r[k][1].max(d)];
        }
    }
    r.into_iter()
        .map(|x| {
            if x[0].is_finite() {
                [0.75 * x[0], 1.25 * x[1]]
            } else {
                [1.0, 2.0]
            }
        })
        .collect()
}

/// Case-2 scenes of the U-Net paper's four parts, written to `out`.
fn options(out: &std::path::Path) -> GenerateOptions {
    GenerateOptions {
        out: out.to_path_buf(),
        count: 1,
        seed: 1,
        case: TargetCase::Two,
        size: 288,
        target: TargetSpec {
            case: TargetCase::Two,
            big_radius_px: 6.0,
            small_radius_px: 3.5,
            end_fraction: 0.65,
        },
        surfaces: vec![Surface::PlasticPlate],
        classes: vec![0, 1, 2, 3],
        max_objects: 4,
        camera_seed: 1,
        arm: false,
        keep_frames: false,
        distractors: 0,
        vary: false,
        recolour_tables: false,
    }
}

#[test]
fn generated_targets_decode_back_to_the_labels() {
    let cfg = CellConfig::default_cell().expect("default cell");
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = GenerateOptions {
        count: 4,
        seed: 42,
        surfaces: vec![Surface::WoodenSlats, Surface::Carpet],
        ..options(dir.path())
    };
    let mut calls = 0;
    let index = generate_sim(&cfg, &opts, &mut |_| calls += 1).expect("generate");
    assert_eq!(calls, 4);
    assert_eq!(index.frames.len(), 4);
    let ds = Dataset::open(dir.path()).expect("open");
    assert_eq!(ds.render_targets(TargetCase::One).expect("case 1"), 4);
    let mut objects = 0;
    for case in [TargetCase::One, TargetCase::Two] {
        let spec = TargetSpec {
            case,
            ..ds.index.target
        };
        let params = LocatorParams::new(
            spec,
            ds.index.classes.iter().map(|c| c.colour).collect(),
            pair_ranges(&ds, &spec),
        );
        let mut ev = Evaluator::new();
        for e in &ds.index.frames {
            let label = ds.label(e).expect("label");
            let img = ds.image(e).expect("image");
            assert_eq!((img.width(), img.height()), (288, 288));
            let name = std::path::Path::new(&e.image).file_name().expect("name");
            let t = image::open(dir.path().join(targets_dir_name(case)).join(name))
                .expect("target")
                .to_rgb8();
            let chw = ChwImage::from_rgb8(&t);
            let view = ChwView {
                width: chw.width,
                height: chw.height,
                data: &chw.data,
            };
            let found = locate_circles(&view, &params).expect("locate");
            let truths: Vec<Truth> = label
                .objects
                .iter()
                .map(|o| Truth {
                    class: o.class.clone(),
                    center_px: o.center_px,
                    angle_deg: o.angle_deg,
                    symmetry_deg: 360.0,
                    visible: 1.0,
                })
                .collect();
            let preds: Vec<Predicted> = found
                .iter()
                .map(|f| Predicted {
                    class: ds.index.classes[f.class].name.clone(),
                    center_px: f.center_px,
                    angle_deg: (-(f.small_px[1] - f.big_px[1]))
                        .atan2(f.small_px[0] - f.big_px[0])
                        .to_degrees(),
                    refined: false,
                })
                .collect();
            ev.add_frame(&truths, &preds);
            if case == TargetCase::Two {
                objects += label.objects.len();
            }
        }
        let r = ev.report();
        assert_eq!(r.precision, 1.0, "{case:?}: {r:?}");
        assert_eq!(r.recall, 1.0, "{case:?}: {r:?}");
        // 8-bit targets: sub-pixel centres survive quantization
        let ce = r.max_center_err_px.expect("matches");
        assert!(ce < 0.15, "{case:?}: max centre error {ce} px");
        // with no symmetry allowed: the canonical end is found, not its opposite
        let ae = r.max_angle_err_deg.expect("matches");
        assert!(ae < 1.5, "{case:?}: max angle error {ae} deg");
    }
    assert!(objects >= 4, "at least one object a frame");
}

#[test]
fn dataset_cli_errors_are_one_line_naming_the_file() {
    let out = Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .args(["eval", "--dataset", "/nonexistent/ds"])
        .output()
        .expect("run pickcell");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/ds/dataset.json"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

#[test]
fn varied_scenes_label_the_share_of_each_part_in_view() {
    let cfg = CellConfig::default_cell().expect("default cell");
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = GenerateOptions {
        count: 40,
        seed: 7,
        surfaces: vec![Surface::OldDesk, Surface::Carpet],
        keep_frames: true,
        distractors: 4,
        vary: true,
        recolour_tables: false,
        ..options(dir.path())
    };
    let index = generate_sim(&cfg, &opts, &mut |_| {}).expect("generate");
    assert!(
        index
            .command
            .as_deref()
            .is_some_and(|c| c.contains("--vary")),
        "{:?}",
        index.command
    );
    let ds = Dataset::open(dir.path()).expect("open");
    let (mut partly, mut empty, mut objects) = (0, 0, 0);
    for e in &ds.index.frames {
        let label = ds.label(e).expect("label");
        if label.objects.is_empty() {
            empty += 1;
        }
        for o in &label.objects {
            objects += 1;
            let v = o.visible.expect("a varied scene labels the visible share");
            assert!(v > 0.0 && v <= 1.0, "{v}");
            if v < 1.0 {
                partly += 1;
            }
        }
    }
    assert!(objects > 40, "{objects} parts");
    assert!(partly >= 3, "parts partly hidden: {partly} of {objects}");
    assert!(empty >= 1, "frames with no part: {empty}");
    // the same seed without the variations: other pictures
    let plain = tempfile::tempdir().expect("tempdir");
    let opts = GenerateOptions {
        out: plain.path().to_path_buf(),
        count: 1,
        vary: false,
        recolour_tables: false,
        ..opts
    };
    generate_sim(&cfg, &opts, &mut |_| {}).expect("generate");
    let a = image::open(dir.path().join("frames/000000.png")).expect("frame");
    let b = image::open(plain.path().join("frames/000000.png")).expect("frame");
    assert_ne!(a.to_rgb8().into_raw(), b.to_rgb8().into_raw());
}

#[test]
fn recoloured_tables_change_the_table_and_leave_the_scene_alone() {
    let cfg = CellConfig::default_cell().expect("default cell");
    let (plain, recoloured) = (
        tempfile::tempdir().expect("tempdir"),
        tempfile::tempdir().expect("tempdir"),
    );
    let opts = GenerateOptions {
        count: 8,
        seed: 9,
        surfaces: vec![Surface::OldDesk, Surface::WoodenSlats],
        ..options(plain.path())
    };
    generate_sim(&cfg, &opts, &mut |_| {}).expect("generate");
    let opts = GenerateOptions {
        out: recoloured.path().to_path_buf(),
        recolour_tables: true,
        ..opts
    };
    let index = generate_sim(&cfg, &opts, &mut |_| {}).expect("generate");
    assert!(
        index
            .command
            .as_deref()
            .is_some_and(|c| c.ends_with("--recolour-tables")),
        "{:?}",
        index.command
    );
    let (a, b) = (
        Dataset::open(plain.path()).expect("open"),
        Dataset::open(recoloured.path()).expect("open"),
    );
    let (mut changed, mut pixels, mut parts) = (0usize, 0usize, 0usize);
    for (ea, eb) in a.index.frames.iter().zip(&b.index.frames) {
        let (la, lb) = (a.label(ea).expect("label"), b.label(eb).expect("label"));
        // the same scenes: parts, poses and labels
        assert_eq!(la.objects, lb.objects);
        let (ia, ib) = (a.image(ea).expect("image"), b.image(eb).expect("image"));
        for (pa, pb) in ia.pixels().zip(ib.pixels()) {
            pixels += 1;
            changed += usize::from(pa != pb);
        }
        // each part's top as it was
        for o in &la.objects {
            let (u, v) = (o.center_px[0].round() as u32, o.center_px[1].round() as u32);
            assert_eq!(
                ia.get_pixel(u, v),
                ib.get_pixel(u, v),
                "{} at {u}, {v}",
                o.class
            );
            parts += 1;
        }
    }
    assert!(parts >= 8, "{parts} parts");
    // the table is most of each picture
    assert!(changed * 2 > pixels, "{changed} of {pixels} pixels changed");
}
