//! The simulated camera served as an IP camera (`sim-device
//! --camera-stream`): a snapshot over HTTP shows the twin as it is at the
//! request, and the twin's operator works between the cell's pictures.

#![cfg(feature = "sim")]

use pickcell::config::CellConfig;
use pickcell::sim::camera::SimCamera;
use pickcell::sim::device::new_cell;
use pickcell::sim::dryrun::operator_rng;
use pickcell::sim::stream::serve_camera;
use pickcell::sim::world::{ScatterOptions, WorldObject};
use pickcell::vision::FrameSource;
use pickcell::vision::source::HttpSnapshot;

/// The cell moved the arm a little since the last picture (the operator
/// takes an arm that stands still at home for three pictures as a cell that
/// found nothing to pick).
fn nudge(cell: &std::sync::Arc<std::sync::Mutex<pickcell::sim::arm::SimCell>>) {
    let mut c = cell.lock().unwrap();
    let mut j = c.arm.true_joints();
    j.base_rad += 0.001;
    c.arm.set_joints(j);
}

fn part_at(x: f64, y: f64) -> WorldObject {
    WorldObject {
        class: 0,
        x_cm: x,
        y_cm: y,
        z_cm: 0.0,
        angle_rad: 0.0,
        held: false,
    }
}

#[test]
fn snapshots_show_the_twin_and_the_operator_empties_the_place_spot_after_it_was_seen() {
    let cfg = CellConfig::default_cell().unwrap();
    let cell = new_cell(&cfg, 3);
    let [px, py] = cfg.place_cm;
    let camera = SimCamera::for_cell(&cfg, 1).unwrap();
    let server = serve_camera(
        "127.0.0.1:0",
        &cfg,
        camera,
        cell.clone(),
        ScatterOptions::default(),
        operator_rng(5),
        5,
    )
    .unwrap();
    // the server laid a table; this test lays its own
    {
        let mut c = cell.lock().unwrap();
        assert!(!c.world.objects.is_empty());
        c.world.objects = vec![part_at(18.0, 9.0), part_at(22.0, 12.0)];
    }
    let url = format!("http://{}/frame.jpg", server.addr);
    let mut cam = HttpSnapshot::new(&url).unwrap();
    nudge(&cell);
    let f = cam.next_frame().unwrap().expect("a frame");
    assert_eq!(
        (f.width_px(), f.height_px()),
        (cfg.camera.width_px, cfg.camera.height_px)
    );
    // a part is placed: the next picture shows it, then the operator takes
    // it away; the parts still to pick stay
    cell.lock().unwrap().world.objects.push(part_at(px, py));
    nudge(&cell);
    cam.next_frame().unwrap().expect("a frame");
    let left: Vec<(f64, f64)> = {
        let c = cell.lock().unwrap();
        c.world.objects.iter().map(|o| (o.x_cm, o.y_cm)).collect()
    };
    assert_eq!(left, vec![(18.0, 9.0), (22.0, 12.0)]);
    // the picture before showed the spot empty: a part there now stays
    // until a picture has shown it
    cell.lock().unwrap().world.objects.push(part_at(px, py));
    assert_eq!(cell.lock().unwrap().world.objects.len(), 3);
    // one part left to pick when a place is seen: it stays, nothing laid
    {
        let mut c = cell.lock().unwrap();
        c.world.objects = vec![part_at(18.0, 9.0), part_at(px, py)];
    }
    nudge(&cell);
    cam.next_frame().unwrap().expect("a frame");
    assert_eq!(cell.lock().unwrap().world.objects, vec![part_at(18.0, 9.0)]);
    // none left after the place: the operator lays a new set (none at the
    // place spot)
    cell.lock().unwrap().world.objects = vec![part_at(px, py)];
    nudge(&cell);
    cam.next_frame().unwrap().expect("a frame");
    {
        let c = cell.lock().unwrap();
        let zone = cfg.cycle.place_zone_cm;
        assert!(c.world.objects.len() >= 2, "{:?}", c.world.objects);
        assert!(
            c.world
                .objects
                .iter()
                .all(|o| (o.x_cm - px).hypot(o.y_cm - py) > zone),
            "{:?}",
            c.world.objects
        );
    }
    // three pictures in a row of an arm standing still at home (the one
    // just taken and two more): the cell found nothing it could take, and
    // the operator lays a new set
    cell.lock().unwrap().world.objects = vec![part_at(18.0, 9.0)];
    cam.next_frame().unwrap().expect("a frame");
    assert_eq!(cell.lock().unwrap().world.objects, vec![part_at(18.0, 9.0)]);
    cam.next_frame().unwrap().expect("a frame");
    assert_ne!(cell.lock().unwrap().world.objects, vec![part_at(18.0, 9.0)]);
    // other paths are refused with a hint
    let bad = HttpSnapshot::new(&format!("http://{}/nothing.jpg", server.addr))
        .unwrap()
        .next_frame();
    let e = bad.expect_err("404").to_string();
    assert!(e.contains("404") && e.contains("nothing.jpg"), "{e}");
}

#[test]
fn a_camera_that_is_not_there_is_one_line_naming_the_url() {
    // a port nothing listens on (bound, then released)
    let addr = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let url = format!("http://{addr}/frame.jpg");
    let e = HttpSnapshot::new(&url)
        .unwrap()
        .next_frame()
        .expect_err("nobody there")
        .to_string();
    assert!(e.contains(&url) && e.contains("cannot connect"), "{e}");
    assert!(!e.contains('\n'));
    assert!(HttpSnapshot::new("ftp://x/frame.jpg").is_err());
    assert!(HttpSnapshot::new("http:///frame.jpg").is_err());
}
