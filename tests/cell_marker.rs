//! The gripper marker closes the loop: the simulated camera draws the ball
//! where the twin's true joints put it, and the cell's eyes find it there
//! through the shipped calibration, even when dead reckoning is a few cm off:
//! the ray through its seen centre passes through its true centre.

#![cfg(feature = "sim")]

use nalgebra::{Point3, Vector3};
use pickcell::arm::ArmModel;
use pickcell::arm::estimate::Ray;
use pickcell::cell::cycle::Eyes;
use pickcell::cell::eyes::VisionEyes;
use pickcell::cell::eyes::make_localizer;
use pickcell::config::{CellConfig, LocalizerKind};
use pickcell::sim::camera::SimCamera;
use pickcell::sim::device::new_cell;
use pickcell::sim::live::LiveSimCamera;
use pickcell::vision::calibration::TableMap;

type Cell = std::sync::Arc<std::sync::Mutex<pickcell::sim::arm::SimCell>>;

/// Eyes searching with `cfg`'s marker over a camera that draws `drawn`'s.
fn eyes_with(cfg: &CellConfig, drawn: &CellConfig) -> (VisionEyes<LiveSimCamera>, Cell) {
    let cell = new_cell(cfg, 3);
    let camera = SimCamera::for_cell(drawn, 1).unwrap();
    let map = TableMap::load(&cfg.camera.calibration, &cfg.camera.table_calibration).unwrap();
    let e = VisionEyes::new(
        cfg,
        LiveSimCamera::new(camera, cell.clone(), 5),
        make_localizer(cfg, LocalizerKind::Sift, &map.camera).unwrap(),
        map,
    );
    (e, cell)
}

fn eyes(cfg: &CellConfig) -> (VisionEyes<LiveSimCamera>, Cell) {
    eyes_with(cfg, cfg)
}

/// How far the point `p` lies from the ray (cm).
fn miss_cm(ray: &Ray, p: [f64; 3]) -> f64 {
    let o = Vector3::from(ray.origin_cm);
    let d = Vector3::from(ray.dir);
    let v = Vector3::from(p) - o;
    (v - d * d.dot(&v)).norm()
}

#[test]
fn both_markers_are_seen_on_the_rays_through_their_true_centres() {
    let cfg = CellConfig::default_cell().unwrap();
    let fm = cfg
        .marker
        .finger
        .expect("the shipped cell has a finger marker");
    let arm = ArmModel::from_config(&cfg);
    let (mut eyes, cell) = eyes(&cfg);
    let mut fingers_seen = 0;
    for (x, y, z) in [
        (18.9, 9.1, 5.2),
        (12.5, 9.6, 5.2),
        (20.0, 12.0, 0.2),
        (15.0, 6.0, 3.0),
    ] {
        let ik = arm
            .ik_table(Point3::new(x, y, z), -std::f64::consts::FRAC_PI_2)
            .unwrap();
        cell.lock().unwrap().arm.set_joints(ik.joints);
        let truth = arm.marker_table(&ik.joints, cfg.marker.offset_cm);
        let finger = arm.finger_marker_table(&ik.joints, fm.radius_cm);
        // dead reckoning off by 1.5 cm in x and 1 cm in z
        let expect = [truth[0] + 1.5, truth[1], truth[2] + 1.0];
        let expect_finger = [finger[0] + 1.5, finger[1], finger[2] + 1.0];
        let look = eyes.find_markers(expect, Some(expect_finger)).unwrap();
        let ray = look
            .gripper
            .unwrap_or_else(|| panic!("marker not found at ({x}, {y}, {z})"));
        // the ray passes within a millimetre of the true centre, whatever
        // the height dead reckoning gave
        let miss = miss_cm(&ray, truth);
        assert!(
            miss < 0.1,
            "({x}, {y}, {z}): the ray misses by {miss:.3} cm"
        );
        // and far from where dead reckoning put the ball
        assert!(miss_cm(&ray, expect) > 0.5);
        // its size gives its distance along the ray, within its own sd
        let (range, sd) = ray.range_cm.expect("the whole ball gives a range");
        let depth = (Vector3::from(truth) - Vector3::from(ray.origin_cm)).norm();
        assert!(
            (range - depth).abs() < 2.5 * sd && sd < 0.6,
            "({x}, {y}, {z}): range {range:.2} cm, true {depth:.2}, sd {sd:.2}"
        );
        if let Some(f) = look.finger {
            fingers_seen += 1;
            // within its own scatter (wider where the arm hides a part of it)
            let miss = miss_cm(&f, finger);
            let depth = (Vector3::from(finger) - Vector3::from(f.origin_cm)).norm();
            let sd = f.sd_rad * depth;
            assert!(
                miss < 0.1_f64.max(2.5 * sd),
                "({x}, {y}, {z}): the finger ray misses by {miss:.3} cm, sd {sd:.3}"
            );
        }
    }
    assert!(
        fingers_seen >= 2,
        "the finger marker was seen {fingers_seen} times of 4"
    );
}

#[test]
fn a_lost_marker_is_found_in_the_whole_picture_and_no_other_colour_is_taken_for_it() {
    let cfg = CellConfig::default_cell().unwrap();
    let arm = ArmModel::from_config(&cfg);
    let (mut eyes, cell) = eyes(&cfg);
    let ik = arm
        .ik_table(Point3::new(18.9, 9.1, 5.2), -std::f64::consts::FRAC_PI_2)
        .unwrap();
    cell.lock().unwrap().arm.set_joints(ik.joints);
    let truth = arm.marker_table(&ik.joints, cfg.marker.offset_cm);
    // dead reckoning says it is 8 cm away, beyond the search window: it is
    // found in the whole picture (its colour is the only one of its kind)
    let far = [truth[0] - 8.0, truth[1] - 6.0, truth[2]];
    let ray = eyes
        .find_markers(far, None)
        .unwrap()
        .gripper
        .expect("found");
    assert!(miss_cm(&ray, truth) < 0.1);
    // no finger marker is looked for where none is expected
    assert_eq!(eyes.find_markers(truth, None).unwrap().finger, None);
    // a ball of another colour is not this cell's marker
    let mut green = cfg.clone();
    green.marker.colour = [20, 200, 40];
    let (mut eyes2, cell2) = eyes_with(&green, &cfg);
    cell2.lock().unwrap().arm.set_joints(ik.joints);
    assert_eq!(eyes2.find_markers(truth, None).unwrap().gripper, None);
    drop(cell);
}
