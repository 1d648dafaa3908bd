//! Calibration on OpenCV's own sample chessboards (`left01..14.jpg`, whose
//! result OpenCV ships as `left_intrinsics.yml`) and on the simulated camera,
//! whose true parameters are known.

#![cfg(feature = "sim")]

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use pickcell::config::CellConfig;
use pickcell::sim::camera::{BoardPose, RenderOptions, SimCamera, TrueCamera};
use pickcell::vision::VisionError;
use pickcell::vision::calibration::{
    BoardOnTable, BoardSpec, CameraCalibration, MarkedPoint, TableCalibration, TableMap,
    calibrate_camera, calibrate_table, calibrate_table_board, read_points,
};
use pickcell::vision::source::{expand_images, read_bgr, write_image};

const DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

/// OpenCV's own result for left01..14, read from the `left_intrinsics.yml`
/// it ships beside them: (fx, fy, cx, cy, rms, flags).
fn opencv_reference() -> (f64, f64, f64, f64, f64, i32) {
    use opencv::core::{FileNodeTraitConst, FileStorage, FileStorageTraitConst, MatTraitConst};
    let path = format!("{DATA}/left_intrinsics.yml");
    let fs = FileStorage::new(&path, opencv::core::FileStorage_READ, "").unwrap();
    assert!(fs.is_opened().unwrap(), "{path} (opencv-doc)");
    let k = fs.get("camera_matrix").unwrap().mat().unwrap();
    let at = |r: i32, c: i32| *k.at_2d::<f64>(r, c).unwrap();
    let rms = fs.get("avg_reprojection_error").unwrap().real().unwrap();
    let flags = fs.get("flags").unwrap().real().unwrap() as i32;
    (at(0, 0), at(1, 1), at(0, 2), at(1, 2), rms, flags)
}

fn left_images() -> Vec<PathBuf> {
    let v = expand_images(&format!("{DATA}/left[0-9][0-9].jpg"))
        .expect("opencv-doc sample data (scripts/setup.sh)");
    assert_eq!(v.len(), 13, "left01..14 without left10");
    v
}

#[test]
fn left_samples_reproduce_opencv_intrinsics() {
    let (ref_fx, ref_fy, ref_cx, ref_cy, ref_rms, flags) = opencv_reference();
    // OpenCV's run fixed the aspect ratio (flags = CALIB_FIX_ASPECT_RATIO)
    assert_eq!(flags, opencv::calib3d::CALIB_FIX_ASPECT_RATIO);
    let board = BoardSpec::parse("9x6", 25.0).unwrap();
    let cal = calibrate_camera(&left_images(), &board, true).unwrap();
    eprintln!(
        "left01..14: fx {:.3} fy {:.3} cx {:.3} cy {:.3} rms {:.4} px (OpenCV: {ref_fx:.3}, {ref_fy:.3}, {ref_cx:.3}, {ref_cy:.3}, {ref_rms:.4})",
        cal.fx, cal.fy, cal.cx, cal.cy, cal.rms_px
    );
    assert_eq!(cal.views.len(), 13);
    assert!(cal.views_rejected.is_empty());
    assert!((cal.fx / ref_fx - 1.0).abs() < 0.01, "fx {}", cal.fx);
    assert!((cal.fy / ref_fy - 1.0).abs() < 0.01, "fy {}", cal.fy);
    assert!((cal.fx - cal.fy).abs() < 1e-6, "aspect ratio fixed");
    assert!((cal.cx - ref_cx).abs() < 3.0, "cx {}", cal.cx);
    assert!((cal.cy - ref_cy).abs() < 3.0, "cy {}", cal.cy);
    assert!(cal.rms_px <= 0.45, "rms {}", cal.rms_px);
    assert_eq!(cal.dist.len(), 5);
}

#[test]
fn pictures_without_a_board_are_listed_and_skipped() {
    let mut imgs = left_images();
    imgs.truncate(5);
    // a 640x480 picture without a board
    let dir = tempfile::tempdir().unwrap();
    let boxy = read_bgr(&Path::new(DATA).join("box.png")).unwrap();
    let mut big = opencv::core::Mat::default();
    opencv::imgproc::resize(
        &boxy,
        &mut big,
        opencv::core::Size::new(640, 480),
        0.0,
        0.0,
        opencv::imgproc::INTER_LINEAR,
    )
    .unwrap();
    let nob = dir.path().join("box.png");
    write_image(&nob, &big).unwrap();
    imgs.push(nob);
    let board = BoardSpec::parse("9x6", 25.0).unwrap();
    let cal = calibrate_camera(&imgs, &board, true).unwrap();
    assert_eq!(cal.views.len(), 5);
    assert_eq!(cal.views_rejected.len(), 1);
    assert!(cal.views_rejected[0].ends_with("box.png"));
    // too few boards is an error, not a bad calibration
    let only_box = vec![dir.path().join("box.png")];
    assert!(matches!(
        calibrate_camera(&only_box, &board, true),
        Err(VisionError::CalibrationFailed { .. })
    ));
}

#[test]
fn board_spec_errors_name_the_option() {
    for bad in ["9", "9x", "axb", "2x6"] {
        match BoardSpec::parse(bad, 25.0) {
            Err(VisionError::Setting { key, .. }) => assert_eq!(key, "--board"),
            other => panic!("{bad}: {other:?}"),
        }
    }
    match BoardSpec::parse("9x6", -1.0) {
        Err(VisionError::Setting { key, .. }) => assert_eq!(key, "--square-mm"),
        other => panic!("{other:?}"),
    }
}

/// Calibrate the simulated camera from rendered boards, as the shipped files were made.
fn sim_calibration(
    cfg: &CellConfig,
    dir: &Path,
) -> (SimCamera, CameraCalibration, TableCalibration) {
    let cam = SimCamera::new(cfg, TrueCamera::for_cell(cfg, 1), RenderOptions::default()).unwrap();
    let poses = cam.calibration_poses(9, 6, 2.5, 12, 3);
    assert_eq!(poses.len(), 12);
    for (i, p) in poses.iter().enumerate() {
        let m = cam.render_board(p, i as u64).unwrap();
        write_image(&dir.join(format!("b{i:02}.png")), &m).unwrap();
    }
    let files = expand_images(&dir.join("b*.png").to_string_lossy()).unwrap();
    let board = BoardSpec::parse("9x6", 25.0).unwrap();
    let cal = calibrate_camera(&files, &board, false).unwrap();
    let flat = BoardPose::flat(9, 6, 2.0, 7.0, 15.0);
    let img = cam.render_board(&flat, 99).unwrap();
    let table = calibrate_table_board(
        &cal,
        &img,
        Path::new("table.png"),
        &BoardOnTable {
            board: BoardSpec::parse("9x6", 20.0).unwrap(),
            origin_cm: [7.0, 15.0],
            x_axis_deg: 0.0,
        },
    )
    .unwrap();
    (cam, cal, table)
}

#[test]
fn simulated_camera_calibration_recovers_the_truth() {
    let cfg = CellConfig::default_cell().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (cam, cal, table) = sim_calibration(&cfg, dir.path());
    let t = &cam.truth;
    let fx_err = (cal.fx / t.fx - 1.0).abs();
    let fy_err = (cal.fy / t.fy - 1.0).abs();
    eprintln!(
        "sim camera: fx {:.3} (true {:.3}, {:.4} %), fy {:.3} (true {:.3}, {:.4} %), cx {:.2} ({:.2}), cy {:.2} ({:.2}), rms {:.4} px",
        cal.fx,
        t.fx,
        fx_err * 100.0,
        cal.fy,
        t.fy,
        fy_err * 100.0,
        cal.cx,
        t.cx,
        cal.cy,
        t.cy,
        cal.rms_px
    );
    assert!(fx_err < 0.005 && fy_err < 0.005);
    assert!(cal.rms_px < 0.2, "rms {}", cal.rms_px);
    // the camera pose from the table board is where the camera really is
    let p = table.camera_position_cm;
    let d = ((p[0] - t.position_cm[0]).powi(2)
        + (p[1] - t.position_cm[1]).powi(2)
        + (p[2] - t.position_cm[2]).powi(2))
    .sqrt();
    assert!(d < 0.3, "camera position {p:?} vs {:?}", t.position_cm);

    // table points all over the workspace, seen at their TRUE pixels, map back within 0.5 mm RMS
    let map = TableMap::new(cal, table).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let ws = &cfg.workspace;
    let (mut sq, mut n, mut worst) = (0.0, 0, 0.0f64);
    for _ in 0..500 {
        let x = rng.gen_range(ws.x_cm.min..ws.x_cm.max);
        let y = rng.gen_range(ws.y_cm.min..ws.y_cm.max);
        let px = t.table_to_px(x, y).unwrap();
        let q = map.px_to_table(px);
        let e_mm = (q[0] - x).hypot(q[1] - y) * 10.0;
        sq += e_mm * e_mm;
        n += 1;
        worst = worst.max(e_mm);
        // and back to the pixel
        let b = map.table_to_px([x, y]);
        assert!((b[0] - px[0]).hypot(b[1] - px[1]) < 0.5, "{b:?} vs {px:?}");
    }
    let rms = (sq / n as f64).sqrt();
    eprintln!("table map over the workspace: RMS {rms:.4} mm, max {worst:.4} mm (500 points)");
    assert!(rms < 0.5, "table map RMS {rms} mm");

    // object tops: a point 1.6 cm above the table maps through the camera ray
    let (x, y, z) = (12.0, 8.0, 1.6);
    let px = t.project([x, y, z]).unwrap();
    let flat = map.px_to_table(px);
    let top = map.px_to_table_at(px, z).unwrap();
    let e_top = (top[0] - x).hypot(top[1] - y) * 10.0;
    let e_flat = (flat[0] - x).hypot(flat[1] - y) * 10.0;
    assert!(e_top < 0.5, "top mapped {e_top} mm off");
    assert!(
        e_flat > 3.0 * e_top,
        "parallax ignored would be {e_flat} mm"
    );
}

#[test]
fn calibration_files_round_trip_and_errors_name_the_file() {
    let cfg = CellConfig::default_cell().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // the shipped files load and fit the simulated camera they were made for
    let map = TableMap::load(
        &root.join(&cfg.camera.calibration),
        &root.join(&cfg.camera.table_calibration),
    )
    .unwrap();
    let t = TrueCamera::for_cell(&cfg, 1);
    assert!((map.camera.fx / t.fx - 1.0).abs() < 0.005);
    let px = t.table_to_px(13.0, 10.0).unwrap();
    let q = map.px_to_table(px);
    assert!((q[0] - 13.0).hypot(q[1] - 10.0) < 0.05, "{q:?}");

    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("camera.toml");
    map.camera.save(&f, "test").unwrap();
    assert_eq!(CameraCalibration::load(&f).unwrap(), map.camera);
    std::fs::write(&f, "fx = 1.0\n").unwrap();
    match CameraCalibration::load(&f) {
        Err(VisionError::Calibration { file, .. }) => assert_eq!(file, f),
        other => panic!("{other:?}"),
    }
    let missing = dir.path().join("nope.toml");
    match TableCalibration::load(&missing) {
        Err(e @ VisionError::Calibration { .. }) => {
            assert!(e.to_string().contains("nope.toml"), "{e}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn marked_points_give_the_same_table_map() {
    let cfg = CellConfig::default_cell().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cam = CameraCalibration::load(&root.join(&cfg.camera.calibration)).unwrap();
    let t = TrueCamera::for_cell(&cfg, 1);
    // six marked points at their true pixels, written as a user would
    let pts = [
        (2.0, 2.0),
        (28.0, 2.0),
        (28.0, 18.0),
        (2.0, 18.0),
        (15.0, 10.0),
        (8.0, 14.0),
    ];
    let mut text = String::from("# u_px v_px x_cm y_cm\n");
    for (x, y) in pts {
        let p = t.table_to_px(x, y).unwrap();
        text.push_str(&format!("{:.3} {:.3} {x} {y}\n", p[0], p[1]));
    }
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("points.txt");
    std::fs::write(&f, &text).unwrap();
    let marked: Vec<MarkedPoint> = read_points(&f).unwrap();
    assert_eq!(marked.len(), 6);
    let table = calibrate_table(&cam, &marked).unwrap();
    assert!(table.residual_rms_mm < 0.2, "{}", table.residual_rms_mm);
    let map = TableMap::new(cam.clone(), table).unwrap();
    let q = map.px_to_table(t.table_to_px(20.0, 5.0).unwrap());
    assert!((q[0] - 20.0).hypot(q[1] - 5.0) < 0.05, "{q:?}");
    // three points cannot make a homography; a bad line names its number
    assert!(matches!(
        calibrate_table(&cam, &marked[..3]),
        Err(VisionError::CalibrationFailed { .. })
    ));
    std::fs::write(&f, "1 2 3 4\n1 2 x 4\n").unwrap();
    match read_points(&f) {
        Err(VisionError::Calibration { key, .. }) => assert_eq!(key, "line 2"),
        other => panic!("{other:?}"),
    }
}
