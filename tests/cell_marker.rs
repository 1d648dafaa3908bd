//! The gripper marker closes the loop: the simulated camera draws the ball
//! where the twin's true joints put it, and the cell's eyes find it there
//! through the shipped calibration, even when dead reckoning is a few cm off.

use nalgebra::Point3;
use pickcell::arm::ArmModel;
use pickcell::cell::cycle::Eyes;
use pickcell::cell::dryrun::make_localizer;
use pickcell::cell::eyes::{LiveSimCamera, VisionEyes};
use pickcell::config::{CellConfig, LocalizerKind};
use pickcell::sim::camera::SimCamera;
use pickcell::sim::device::new_cell;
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

#[test]
fn the_marker_is_found_where_the_true_joints_put_it() {
    let cfg = CellConfig::default_cell().unwrap();
    let arm = ArmModel::from_config(&cfg);
    let (mut eyes, cell) = eyes(&cfg);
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
        // dead reckoning off by 1.5 cm in x and 1 cm in z
        let expect = [truth[0] + 1.5, truth[1], truth[2] + 1.0];
        let fix = eyes
            .find_marker(expect)
            .unwrap()
            .unwrap_or_else(|| panic!("marker not found at ({x}, {y}, {z})"));
        // the ray is cut at the expected (wrong) height: the error that
        // leaves is the height error times the ray's slope
        let tol = 0.05 + 1.0 * 0.35;
        assert!(
            (fix.x_cm - truth[0]).abs() < tol && (fix.y_cm - truth[1]).abs() < tol,
            "({x}, {y}, {z}): seen ({:.2}, {:.2}), true ({:.2}, {:.2})",
            fix.x_cm,
            fix.y_cm,
            truth[0],
            truth[1]
        );
        // at the right height it is within a millimetre
        let fix = eyes.find_marker(truth).unwrap().unwrap();
        let err = (fix.x_cm - truth[0]).hypot(fix.y_cm - truth[1]);
        assert!(err < 0.1, "({x}, {y}, {z}): {err:.3} cm off");
    }
}

#[test]
fn no_marker_is_reported_where_there_is_none() {
    let cfg = CellConfig::default_cell().unwrap();
    let arm = ArmModel::from_config(&cfg);
    let (mut eyes, cell) = eyes(&cfg);
    let ik = arm
        .ik_table(Point3::new(18.9, 9.1, 5.2), -std::f64::consts::FRAC_PI_2)
        .unwrap();
    cell.lock().unwrap().arm.set_joints(ik.joints);
    let truth = arm.marker_table(&ik.joints, cfg.marker.offset_cm);
    // dead reckoning says it is 8 cm away: the search window does not reach it
    let far = [truth[0] - 8.0, truth[1] - 6.0, truth[2]];
    assert_eq!(eyes.find_marker(far).unwrap(), None);
    assert!(eyes.find_marker(truth).unwrap().is_some());
    // a ball of another colour is not this cell's marker
    let mut green = cfg.clone();
    green.marker.colour = [20, 200, 40];
    let (mut eyes2, cell2) = eyes_with(&green, &cfg);
    cell2.lock().unwrap().arm.set_joints(ik.joints);
    assert_eq!(eyes2.find_marker(truth).unwrap(), None);
    drop(cell);
}
