//! The pose refinement (`vision::refine`) on frames of the simulated camera
//! with known truth: started from a coarse pose as poor as the U-Net's (or
//! worse), it must give the labels' centre and angle back far more
//! precisely; it must not report a part where there is none, nor follow a
//! start that is too far off; bad input is an error, not a panic.
//!
//! The refiner knows only what a real controller knows: the shipped camera
//! calibration (made from board pictures, not the simulator's true camera)
//! and the shipped snapshots.

#![cfg(feature = "sim")]

use std::path::Path;

use opencv::core::{Mat, MatTraitConst, Scalar};
use pickcell::config::CellConfig;
use pickcell::sim::camera::Surface;
use pickcell::sim::scenes::{GenerateOptions, generate_sim};
use pickcell::vision::angle_diff_deg;
use pickcell::vision::calibration::CameraCalibration;
use pickcell::vision::dataset::Dataset;
use pickcell::vision::refine::{Kept, Outcome, PoseRefiner, RefineOptions};
use pickcell::vision::source::read_bgr;
use pickcell::vision::targets::{TargetCase, TargetSpec};
use pickcell::vision::unet::LONE_STEP_DEG;
use pickcell::vision::{VisionError, angle_of_px};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const CLASSES: [&str; 4] = ["aluminium", "plastic", "metal-a", "metal-b"];

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn refiner() -> PoseRefiner {
    refiner_with(RefineOptions::default())
}

fn refiner_with(opts: RefineOptions) -> PoseRefiner {
    let cam = CameraCalibration::load(&root().join("calibration/camera.toml")).expect("camera");
    let classes: Vec<(String, f64)> = CLASSES.iter().map(|c| (c.to_string(), 180.0)).collect();
    PoseRefiner::load(cam, &root().join("models/sift"), &classes, opts).expect("refiner")
}

/// A few frames of the simulated camera, with labels in frame pixels.
struct Truth {
    frame: Mat,
    frame_index: usize,
    class: usize,
    center_px: [f64; 2],
    angle_deg: f64,
}

fn scenes(seed: u64, count: usize) -> (tempfile::TempDir, Vec<Truth>) {
    let cfg = CellConfig::default_cell().expect("default cell");
    let dir = tempfile::tempdir().expect("tempdir");
    let classes: Vec<usize> = CLASSES
        .iter()
        .map(|n| {
            cfg.classes
                .iter()
                .position(|c| &c.name == n)
                .expect("class")
        })
        .collect();
    let opts = GenerateOptions {
        out: dir.path().to_path_buf(),
        count,
        seed,
        case: TargetCase::Two,
        size: 288,
        // the targets are not used here: only frames and labels
        target: TargetSpec::default(),
        surfaces: vec![Surface::Carpet, Surface::OldDesk, Surface::AntiSlipGreen],
        classes,
        max_objects: 4,
        camera_seed: 1,
        arm: false,
        keep_frames: true,
        distractors: 0,
        vary: false,
        recolour_tables: false,
    };
    generate_sim(&cfg, &opts, &mut |_| {}).expect("generate");
    let ds = Dataset::open(dir.path()).expect("open");
    let mut out = Vec::new();
    for (fi, e) in ds.index.frames.iter().enumerate() {
        let label = ds.label(e).expect("label");
        let frame = read_bgr(&ds.dir.join(e.frame.as_deref().expect("kept frame"))).expect("frame");
        let (fw, fh) = (640.0, 480.0);
        let (sx, sy) = (fw / f64::from(label.width), fh / f64::from(label.height));
        let to_frame = |p: [f64; 2]| [(p[0] + 0.5) * sx - 0.5, (p[1] + 0.5) * sy - 0.5];
        for o in &label.objects {
            let c = to_frame(o.center_px);
            let end = to_frame(o.end_px);
            out.push(Truth {
                frame: frame.try_clone().expect("clone"),
                frame_index: fi,
                class: CLASSES.iter().position(|n| *n == o.class).expect("class"),
                center_px: c,
                angle_deg: angle_of_px(end[0] - c[0], end[1] - c[1]),
            });
        }
    }
    (dir, out)
}

#[test]
fn refinement_recovers_the_labelled_pose_from_a_coarse_start() {
    let r = refiner();
    let (_dir, truths) = scenes(77, 8);
    assert!(truths.len() >= 12, "only {} objects", truths.len());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut n, mut refined) = (0usize, 0usize);
    let (mut e_angle, mut e_centre, mut e0_angle) = (0.0, 0.0, 0.0);
    for t in &truths {
        // a start as poor as the U-Net's circles, and worse: up to 1 px, 2 degrees
        let c0 = [
            t.center_px[0] + rng.gen_range(-1.0..1.0),
            t.center_px[1] + rng.gen_range(-1.0..1.0),
        ];
        let a0 = t.angle_deg + rng.gen_range(-2.0..2.0);
        let grey = r.prepare(&t.frame).expect("prepare");
        n += 1;
        e0_angle += angle_diff_deg(a0, t.angle_deg, 180.0);
        match r.refine(&grey, t.class, c0, a0).expect("refine") {
            Outcome::Refined {
                center_px,
                angle_deg,
                correlation,
                ..
            } => {
                refined += 1;
                assert!((0.8..=1.0 + 1e-9).contains(&correlation));
                e_angle += angle_diff_deg(angle_deg, t.angle_deg, 180.0);
                e_centre += (center_px[0] - t.center_px[0]).hypot(center_px[1] - t.center_px[1]);
            }
            other => eprintln!("kept the start: {other:?}"),
        }
    }
    assert!(refined * 100 >= 95 * n, "refined {refined} of {n} objects");
    let (ma, mc) = (e_angle / refined as f64, e_centre / refined as f64);
    eprintln!(
        "{refined}/{n} refined: angle {:.3} -> {ma:.3} deg, centre {mc:.3} frame px",
        e0_angle / n as f64
    );
    // measured on 1031 test-set objects: 0.046 deg, 0.08 frame px
    assert!(ma < 0.1, "mean angle error {ma:.3} deg");
    assert!(mc < 0.2, "mean centre error {mc:.3} px");
}

#[test]
fn nothing_is_refined_where_there_is_no_part_or_the_start_is_far_off() {
    let r = refiner();
    let (_dir, truths) = scenes(78, 4);
    let t = &truths[0];
    let grey = r.prepare(&t.frame).expect("prepare");
    // a start 15 px along the part's axis and beyond: not the same fit
    let (s, c) = t.angle_deg.to_radians().sin_cos();
    for off in [15.0, 40.0] {
        let far = [t.center_px[0] + off * c, t.center_px[1] - off * s];
        let out = r.refine(&grey, t.class, far, t.angle_deg).expect("refine");
        assert!(
            matches!(out, Outcome::Kept(_)),
            "refined from {off} px off: {out:?}"
        );
    }
    // empty table: a picture of the bare surface in a corner of the frame
    let mut bare = 0;
    for corner in bare_corners(&truths, t.frame_index) {
        bare += 1;
        let out = r.refine(&grey, 0, corner, 0.0).expect("refine");
        assert!(
            matches!(out, Outcome::Kept(_)),
            "a part refined on bare table at {corner:?}: {out:?}"
        );
    }
    assert!(bare > 0, "no bare corner in the test frame");
    assert_eq!(
        r.refine(&grey, CLASSES.len(), t.center_px, t.angle_deg)
            .expect("refine"),
        Outcome::Kept(Kept::UnknownClass)
    );
    assert_eq!(
        r.refine(&grey, 0, [f64::NAN, 3.0], 0.0).expect("refine"),
        Outcome::Kept(Kept::NoConvergence)
    );
}

/// The corners of frame `frame_index` more than 80 px from each of its parts:
/// bare table.
/// Each frame of the test scenes once, with its bare corners.
fn bare_frames(truths: &[Truth]) -> Vec<(&Mat, Vec<[f64; 2]>)> {
    truths
        .iter()
        .enumerate()
        .filter(|(i, t)| !truths[..*i].iter().any(|o| o.frame_index == t.frame_index))
        .map(|(_, t)| (&t.frame, bare_corners(truths, t.frame_index)))
        .collect()
}

fn bare_corners(truths: &[Truth], frame_index: usize) -> Vec<[f64; 2]> {
    [[60.0, 60.0], [580.0, 60.0], [60.0, 420.0], [580.0, 420.0]]
        .into_iter()
        .filter(|c| {
            truths
                .iter()
                .filter(|o| o.frame_index == frame_index)
                .all(|o| (o.center_px[0] - c[0]).hypot(o.center_px[1] - c[1]) > 80.0)
        })
        .collect()
}

#[test]
fn with_a_rejection_bound_bare_table_is_rejected_and_real_parts_never_are() {
    // as shipped: an end of the snapshot alone may refine a detection
    let opts = RefineOptions {
        reject_below: 0.5,
        from_end: true,
        ..RefineOptions::default()
    };
    let r = refiner_with(opts);
    let (_dir, truths) = scenes(79, 6);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for t in &truths {
        let grey = r.prepare(&t.frame).expect("prepare");
        let c0 = [
            t.center_px[0] + rng.gen_range(-1.0..1.0),
            t.center_px[1] + rng.gen_range(-1.0..1.0),
        ];
        let out = r
            .refine(&grey, t.class, c0, t.angle_deg + rng.gen_range(-2.0..2.0))
            .expect("refine");
        assert!(
            !matches!(out, Outcome::Rejected { .. }),
            "a part in plain view rejected: {out:?}"
        );
    }
    // bare table, 80 px or more from every part of its frame
    let mut rejected = 0;
    let mut bare = 0;
    for (frame, corners) in bare_frames(&truths) {
        let grey = r.prepare(frame).expect("prepare");
        for corner in corners {
            bare += 1;
            for class in 0..CLASSES.len() {
                match r.refine(&grey, class, corner, 30.0).expect("refine") {
                    Outcome::Rejected { correlation } => {
                        assert!(correlation.is_nan() || correlation < 0.5, "{correlation}");
                        rejected += 1;
                    }
                    Outcome::Refined { .. } => panic!("a part refined on bare table at {corner:?}"),
                    Outcome::Kept(_) => {}
                }
            }
        }
    }
    assert!(bare > 0, "no bare corner in the test frames");
    // an alignment that converges from no start is no part either: a flat
    // grey frame, where ECC has no gradient to follow (kept without the bound)
    let flat = Mat::new_rows_cols_with_default(480, 640, opencv::core::CV_8UC3, Scalar::all(128.0))
        .expect("mat");
    let grey = r.prepare(&flat).expect("prepare");
    match r.refine(&grey, 0, [320.0, 240.0], 10.0).expect("refine") {
        Outcome::Rejected { correlation } => assert!(correlation.is_nan(), "{correlation}"),
        other => panic!("a start that converges nowhere kept: {other:?}"),
    }
    let unbounded = refiner();
    let grey = unbounded.prepare(&flat).expect("prepare");
    assert_eq!(
        unbounded
            .refine(&grey, 0, [320.0, 240.0], 10.0)
            .expect("refine"),
        Outcome::Kept(Kept::NoConvergence)
    );
    eprintln!(
        "bare table: {rejected} of {} starts rejected",
        bare * CLASSES.len()
    );
    assert!(
        rejected * 2 >= bare * CLASSES.len(),
        "only {rejected} of {} starts on bare table rejected",
        bare * CLASSES.len()
    );
}

/// `frame` with quadrilaterals painted over flat grey, their corners given
/// along the part's axis and across it (px from its centre).
fn paint_over(frame: &Mat, t: &Truth, quads: &[[(f64, f64); 4]]) -> Mat {
    use opencv::core::{Point, Vector};
    let mut out = frame.try_clone().expect("clone");
    let (s, c) = t.angle_deg.to_radians().sin_cos();
    // the axis in frame px (v down) and across it
    let (ax, ac) = ([c, -s], [s, c]);
    let at = |(along, across): (f64, f64)| {
        Point::new(
            (t.center_px[0] + along * ax[0] + across * ac[0]).round() as i32,
            (t.center_px[1] + along * ax[1] + across * ac[1]).round() as i32,
        )
    };
    for q in quads {
        let poly: Vector<Point> = q.iter().map(|&p| at(p)).collect();
        opencv::imgproc::fill_convex_poly_def(&mut out, &poly, Scalar::all(128.0)).expect("fill");
    }
    out
}

/// `frame` with the part's `-axis` end, from 3 px short of its centre on,
/// painted over flat grey: a part half under a sheet of card.
fn cover_one_end(frame: &Mat, t: &Truth) -> Mat {
    paint_over(
        frame,
        t,
        &[[(-3.0, -25.0), (-3.0, 25.0), (-45.0, 25.0), (-45.0, -25.0)]],
    )
}

/// `frame` with two opposite corners of the part painted over flat grey:
/// beyond `from` of its reach along the axis, on one side of it at the
/// `+axis` end and on the other at the `-axis` end. No end and no side
/// of the part is then wholly in view.
fn cover_two_corners(frame: &Mat, t: &Truth, reach: [f64; 2], from: f64) -> Mat {
    let (a0, a1, b1) = (from * reach[0], reach[0] + 15.0, reach[1] + 15.0);
    let corner = |sign: f64| {
        [
            (sign * a0, 0.0),
            (sign * a1, 0.0),
            (sign * a1, sign * b1),
            (sign * a0, sign * b1),
        ]
    };
    paint_over(frame, t, &[corner(1.0), corner(-1.0)])
}

/// Each part of `truths` covered by `cover` and refined from a start up
/// to 1 px and 2 deg off (seeded), by a refiner that aligns the whole
/// snapshot only and by the shipped one: parts, those the first refines,
/// those the second refines from part of its snapshot (`from_end`), and
/// these ones' mean angle (deg) and centre (px) errors.
fn refine_covered(
    truths: &[Truth],
    seed: u64,
    what: &str,
    cover: impl Fn(&Truth, &PoseRefiner) -> Mat,
) -> (usize, usize, usize, f64, f64) {
    let with = shipped_refiner();
    let without = refiner_with(RefineOptions {
        reject_below: 0.5,
        ..RefineOptions::default()
    });
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut n, mut partial, mut whole, mut e_angle, mut e_centre) = (0, 0, 0, 0.0, 0.0);
    for t in truths {
        let frame = cover(t, &with);
        let c0 = [
            t.center_px[0] + rng.gen_range(-1.0..1.0),
            t.center_px[1] + rng.gen_range(-1.0..1.0),
        ];
        let a0 = t.angle_deg + rng.gen_range(-2.0..2.0);
        n += 1;
        let grey = without.prepare(&frame).expect("prepare");
        if matches!(
            without.refine(&grey, t.class, c0, a0).expect("refine"),
            Outcome::Refined { .. }
        ) {
            whole += 1;
        }
        match with.refine(&grey, t.class, c0, a0).expect("refine") {
            Outcome::Refined {
                center_px,
                angle_deg,
                from_end: true,
                ..
            } => {
                partial += 1;
                e_angle += angle_diff_deg(angle_deg, t.angle_deg, 180.0);
                e_centre += (center_px[0] - t.center_px[0]).hypot(center_px[1] - t.center_px[1]);
            }
            Outcome::Refined { .. } => {}
            other => eprintln!("{what}, not refined: {other:?}"),
        }
    }
    let (ma, mc) = (e_angle / partial as f64, e_centre / partial as f64);
    eprintln!(
        "{n} parts {what}: {whole} refined from the whole snapshot, {partial} from part of it \
         (angle {ma:.3} deg, centre {mc:.3} px)"
    );
    (n, whole, partial, ma, mc)
}

#[test]
fn a_part_with_one_end_hidden_is_refined_from_the_end_that_shows() {
    let (_dir, truths) = scenes(80, 6);
    let (n, whole, from_end, ma, mc) =
        refine_covered(&truths, 7, "half hidden", |t, _| cover_one_end(&t.frame, t));
    assert!(whole * 2 < n, "{whole} of {n} refined although half hidden");
    assert!(
        from_end * 10 >= n * 9,
        "{from_end} of {n} refined from an end"
    );
    assert!(ma < 0.3, "mean angle error {ma:.3} deg from an end");
    assert!(mc < 0.4, "mean centre error {mc:.3} px from an end");
}

/// A part with two opposite corners covered shows neither end nor side
/// whole: the cells of the snapshot that match where the best alignment
/// put it align it (`visible_cells`), as precisely as an end does.
#[test]
fn a_part_with_two_corners_covered_is_refined_from_the_cells_in_view() {
    let (_dir, truths) = scenes(81, 6);
    // 40 % of each part covered, a corner at each end
    let (n, whole, partial, ma, mc) =
        refine_covered(&truths, 8, "with two corners covered", |t, r| {
            cover_two_corners(&t.frame, t, r.reach_px(t.class).expect("class"), 0.2)
        });
    assert!(
        whole * 2 < n,
        "{whole} of {n} refined whole although covered"
    );
    // without the cells, 2 of these 15 were refined (from an end, 1.5 deg)
    assert!(
        partial * 10 >= n * 9,
        "{partial} of {n} refined from the cells"
    );
    // two strips on opposite sides hold the angle less well than a whole
    // end (0.64 deg here, against 0.14 from an end), still within the
    // refinement's bounds and better than the network's 1.2 deg
    assert!(ma < 1.0, "mean angle error {ma:.3} deg");
    assert!(mc < 0.4, "mean centre error {mc:.3} px");
}

#[test]
fn bad_input_is_an_error_naming_what_is_wrong() {
    let r = refiner();
    let small = Mat::new_rows_cols_with_default(240, 320, opencv::core::CV_8UC3, Scalar::all(0.0))
        .expect("mat");
    match r.prepare(&small) {
        Err(VisionError::BadFrame { reason }) => {
            assert!(
                reason.contains("320x240") && reason.contains("640x480"),
                "{reason}"
            )
        }
        other => panic!("expected BadFrame, got {:?}", other.err()),
    }
    let cam = CameraCalibration::load(&root().join("calibration/camera.toml")).expect("camera");
    let classes = vec![("no-such-part".to_string(), 180.0)];
    match PoseRefiner::load(
        cam,
        &root().join("models/sift"),
        &classes,
        RefineOptions::default(),
    ) {
        Err(VisionError::Model { name, path, reason }) => {
            assert_eq!(name, "no-such-part");
            assert!(
                path.ends_with("models/sift/no-such-part.png"),
                "{}",
                path.display()
            );
            assert!(reason.contains("localizer.sift_models"), "{reason}");
        }
        other => panic!("expected a Model error, got {other:?}"),
    }
}

/// `sift-model --table-angle-deg`'s axis: a part laid at a known table angle
/// appears at the angle the calibration predicts (against the simulator's
/// true projection), anywhere on the table.
#[test]
fn the_calibrated_snapshot_axis_matches_the_true_picture() {
    use pickcell::sim::camera::SimCamera;
    use pickcell::sim::world::{World, WorldObject};
    use pickcell::vision::calibration::TableMap;
    use pickcell::vision::sift::snapshot_axis_deg;
    let cfg = CellConfig::default_cell().expect("cell");
    let map = TableMap::load(
        &root().join(&cfg.camera.calibration),
        &root().join(&cfg.camera.table_calibration),
    )
    .expect("calibration");
    let cam = SimCamera::for_cell(&cfg, 1).expect("camera");
    let ws = &cfg.workspace;
    let mut worst: f64 = 0.0;
    for (fx, fy, deg) in [
        (0.5, 0.5, 0.0),
        (0.15, 0.2, 30.0),
        (0.85, 0.8, -60.0),
        (0.2, 0.85, 90.0),
    ] {
        let world = World {
            objects: vec![WorldObject {
                class: 0,
                x_cm: ws.x_cm.min + fx * (ws.x_cm.max - ws.x_cm.min),
                y_cm: ws.y_cm.min + fy * (ws.y_cm.max - ws.y_cm.min),
                z_cm: 0.0,
                angle_rad: f64::to_radians(deg),
                held: false,
            }],
        };
        let (c, truth) = cam.true_object_px(&world, 0).expect("in view");
        let h = cfg.classes[0].height_cm;
        let a = snapshot_axis_deg(&map, c, h, deg, false).expect("on the table");
        worst = worst.max(angle_diff_deg(a, truth, 180.0));
        // a snapshot turned a quarter counter-clockwise turns its axis with it
        let t = snapshot_axis_deg(&map, c, h, deg, true).expect("on the table");
        assert!(angle_diff_deg(t, a + 90.0, 360.0) < 1e-9, "{t} vs {a}");
    }
    // the shipped calibration against the true camera: measured 0.005 deg at the middle
    assert!(
        worst < 0.05,
        "calibrated axis off the truth by {worst:.3} deg"
    );
}

/// The poses a part could have whose big circle (its centre, case 2) is
/// all the network painted: one every `LONE_STEP_DEG` over a half turn, the
/// first at `phase` (deg), as the U-Net localizer makes them.
fn hypotheses_about(c: [f64; 2], phase: f64) -> Vec<([f64; 2], f64)> {
    let n = (180.0 / LONE_STEP_DEG).round() as u32;
    (0..n)
        .map(|k| (c, phase + LONE_STEP_DEG * f64::from(k)))
        .collect()
}

/// The refiner with the shipped config's rejection bound and ends.
fn shipped_refiner() -> PoseRefiner {
    refiner_with(RefineOptions {
        reject_below: 0.5,
        from_end: true,
        ..RefineOptions::default()
    })
}

#[test]
fn a_search_from_one_circle_finds_the_part_whole_or_half_hidden_and_nothing_on_bare_table() {
    let (_dir, truths) = scenes(81, 6);
    let r = shipped_refiner();
    let (shift, turn) = (r.max_shift_px(), 0.5 * LONE_STEP_DEG + r.max_turn_deg());
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (mut n, mut found, mut e_angle, mut e_centre) = (0, 0, 0.0f64, 0.0f64);
    for (k, t) in truths.iter().enumerate() {
        // every other part with one end under card
        let frame = if k % 2 == 1 {
            cover_one_end(&t.frame, t)
        } else {
            t.frame.try_clone().expect("clone")
        };
        let grey = r.prepare(&frame).expect("prepare");
        // the circle off the true centre by up to 1 px; no hypothesis
        // nearer the true angle than chance puts it
        let c0 = [
            t.center_px[0] + rng.gen_range(-1.0..1.0),
            t.center_px[1] + rng.gen_range(-1.0..1.0),
        ];
        let hyps = hypotheses_about(c0, rng.gen_range(0.0..LONE_STEP_DEG));
        n += 1;
        match r
            .search(&grey, t.class, &hyps, shift, turn)
            .expect("search")
        {
            Some(f) => {
                found += 1;
                let ea = angle_diff_deg(f.angle_deg, t.angle_deg, 180.0);
                let ec = (f.center_px[0] - t.center_px[0]).hypot(f.center_px[1] - t.center_px[1]);
                e_angle = e_angle.max(ea);
                e_centre = e_centre.max(ec);
                assert!(f.correlation >= 0.5, "{f:?}");
                // the part it found covers its own circle, not a point off it
                assert!(r.covers(t.class, f.center_px, f.angle_deg, c0));
                let (s, c) = f.angle_deg.to_radians().sin_cos();
                let beyond = [f.center_px[0] + 60.0 * c, f.center_px[1] - 60.0 * s];
                assert!(!r.covers(t.class, f.center_px, f.angle_deg, beyond));
            }
            None => eprintln!(
                "not found from one circle: class {} at {:.1} deg (covered: {})",
                t.class,
                t.angle_deg,
                k % 2
            ),
        }
    }
    eprintln!(
        "{found} of {n} parts found from one circle, worst {e_angle:.2} deg, {e_centre:.2} px"
    );
    assert!(found * 10 >= n * 9, "{found} of {n} found");
    assert!(e_angle < 1.0, "worst angle {e_angle:.2} deg");
    assert!(e_centre < 1.0, "worst centre {e_centre:.2} px");
    // bare table and a flat frame: no part, whichever class is looked for
    let mut bare = 0;
    for (frame, corners) in bare_frames(&truths) {
        let grey = r.prepare(frame).expect("prepare");
        for corner in corners {
            for class in 0..CLASSES.len() {
                bare += 1;
                let f = r
                    .search(&grey, class, &hypotheses_about(corner, 5.0), shift, turn)
                    .expect("search");
                assert!(
                    f.is_none(),
                    "a part found on bare table at {corner:?}: {f:?}"
                );
            }
        }
    }
    assert!(bare > 0, "no bare corner in the test frames");
    let flat = Mat::new_rows_cols_with_default(480, 640, opencv::core::CV_8UC3, Scalar::all(128.0))
        .expect("mat");
    let grey = r.prepare(&flat).expect("prepare");
    let hyps = hypotheses_about([320.0, 240.0], 0.0);
    assert_eq!(
        r.search(&grey, 0, &hyps, shift, turn).expect("search"),
        None
    );
    // no usable hypothesis, or an unknown class: nothing, and no panic
    assert_eq!(r.search(&grey, 0, &[], shift, turn).expect("search"), None);
    assert_eq!(
        r.search(&grey, 0, &[([f64::NAN, 1.0], 0.0)], shift, turn)
            .expect("search"),
        None
    );
    assert_eq!(
        r.search(&grey, CLASSES.len(), &hyps, shift, turn)
            .expect("search"),
        None
    );
}
