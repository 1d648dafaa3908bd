//! The simulated camera: deterministic, consistent with its own ground truth,
//! the arm occludes what is under it; and the image-file frame source.

#![cfg(feature = "sim")]

use opencv::core::{MatTraitConst, MatTraitConstManual};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use pickcell::arm::Joints;
use pickcell::config::CellConfig;
use pickcell::sim::camera::{BoardPose, RenderOptions, SimCamera, SimFrames, Surface, TrueCamera};
use pickcell::sim::world::{ScatterOptions, World, WorldObject};
use pickcell::vision::calibration::{BoardSpec, find_corners};
use pickcell::vision::source::{ImageFiles, expand_images, write_image};
use pickcell::vision::{FrameSource, VisionError};

fn bytes(m: &opencv::core::Mat) -> Vec<u8> {
    m.data_bytes().unwrap().to_vec()
}

fn cfg() -> CellConfig {
    CellConfig::default_cell().unwrap()
}

#[test]
fn rendering_is_deterministic_and_frames_vary() {
    let cfg = cfg();
    let cam = SimCamera::for_cell(&cfg, 1).unwrap();
    let world = World::scatter(
        &cfg,
        &ScatterOptions::default(),
        &mut ChaCha8Rng::seed_from_u64(2),
    );
    let a = cam.render(&world, Some(&cfg.home), 7).unwrap();
    let b = cam.render(&world, Some(&cfg.home), 7).unwrap();
    let c = cam.render(&world, Some(&cfg.home), 8).unwrap();
    assert_eq!((a.cols(), a.rows()), (640, 480));
    assert_eq!(bytes(&a), bytes(&b), "same inputs, same picture");
    let diff = bytes(&a)
        .iter()
        .zip(bytes(&c))
        .filter(|(x, y)| *x != y)
        .count();
    assert!(
        diff > 100_000,
        "lighting and noise change between frames ({diff} bytes differ)"
    );
}

#[test]
fn six_surfaces_look_different() {
    let cfg = cfg();
    let world = World::default();
    let mut means = Vec::new();
    for s in Surface::PROCEDURAL {
        let cam = SimCamera::new(
            &cfg,
            TrueCamera::for_cell(&cfg, 1),
            RenderOptions {
                surface: s.clone(),
                lighting_change: false,
                noise_sigma: 0.0,
                ..RenderOptions::default()
            },
        )
        .unwrap();
        let m = cam.render(&world, None, 1).unwrap();
        let b = bytes(&m);
        let mean: [f64; 3] = [0, 1, 2].map(|k| {
            b.iter().skip(k).step_by(3).map(|&x| x as f64).sum::<f64>() / (b.len() / 3) as f64
        });
        means.push((s.name(), mean));
    }
    for i in 0..means.len() {
        for j in i + 1..means.len() {
            let d: f64 = (0..3).map(|k| (means[i].1[k] - means[j].1[k]).abs()).sum();
            assert!(
                d > 6.0,
                "{} and {} look alike: {:?} {:?}",
                means[i].0,
                means[j].0,
                means[i].1,
                means[j].1
            );
        }
    }
}

#[test]
fn rendered_board_corners_are_at_their_true_pixels() {
    let cfg = cfg();
    let cam = SimCamera::for_cell(&cfg, 4).unwrap();
    let pose = BoardPose::flat(9, 6, 2.0, 7.0, 15.0);
    let m = cam.render_board(&pose, 1).unwrap();
    let corners = find_corners(&m, &BoardSpec::parse("9x6", 20.0).unwrap())
        .unwrap()
        .expect("board found");
    // the corner nearest the top-left is inner corner (0, 0)
    let mut worst: f64 = 0.0;
    let reversed = corners[0][0] + corners[0][1] > corners[53][0] + corners[53][1];
    for (k, c) in corners.iter().enumerate() {
        let k = if reversed { 53 - k } else { k };
        let t = cam
            .truth
            .project(pose.corner_cm((k % 9) as u32, (k / 9) as u32))
            .unwrap();
        worst = worst.max((t[0] - c[0]).hypot(t[1] - c[1]));
    }
    assert!(worst < 0.15, "corner {worst} px from its true pixel");
}

#[test]
fn the_arm_occludes_an_object_under_it() {
    let cfg = cfg();
    let cam = SimCamera::new(
        &cfg,
        TrueCamera::for_cell(&cfg, 1),
        RenderOptions {
            lighting_change: false,
            noise_sigma: 0.0,
            ..RenderOptions::default()
        },
    )
    .unwrap();
    // arm reaching forward over the table, base angle 0 (table +y), forearm low
    let j = Joints::from_deg(0.0, 30.0, -60.0, -60.0, 2.0);
    let model = pickcell::arm::ArmModel::from_config(&cfg);
    let chain = model.planar_chain(&j);
    // a point on the forearm, on the table below it
    let (r, _) = ((chain[1].0 + chain[2].0) / 2.0, 0.0);
    let p = model.base_to_table(nalgebra::Point3::new(r, 0.0, 0.0));
    let class = cfg
        .classes
        .iter()
        .position(|c| c.name == "matchbox")
        .unwrap();
    let world = World {
        objects: vec![WorldObject {
            class,
            x_cm: p.x,
            y_cm: p.y,
            z_cm: 0.0,
            angle_rad: 0.0,
            held: false,
        }],
    };
    let (c, _) = cam.true_object_px(&world, 0).unwrap();
    let at = |m: &opencv::core::Mat| {
        let px = m
            .at_2d::<opencv::core::Vec3b>(c[1].round() as i32, c[0].round() as i32)
            .unwrap();
        [px[0], px[1], px[2]]
    };
    let free = cam.render(&world, None, 1).unwrap();
    let covered = cam.render(&world, Some(&j), 1).unwrap();
    let a = at(&free);
    let b = at(&covered);
    let bright = |p: [u8; 3]| p.iter().map(|&x| x as u32).sum::<u32>();
    assert!(
        bright(b) < 90,
        "the dark arm covers the object centre: {b:?}"
    );
    assert!(
        bright(a) > 150,
        "the matchbox top is bright without the arm: {a:?}"
    );
}

#[test]
fn sim_frames_and_image_files_deliver_in_order() {
    let cfg = cfg();
    let cam = SimCamera::for_cell(&cfg, 1).unwrap();
    let mut src = SimFrames::new(cam, World::default(), None, 3);
    src.limit = Some(2);
    let f0 = src.next_frame().unwrap().unwrap();
    let f1 = src.next_frame().unwrap().unwrap();
    assert!(src.next_frame().unwrap().is_none());
    assert_eq!((f0.index, f1.index), (0, 1));
    assert!(f1.timestamp_ms > f0.timestamp_ms);

    let dir = tempfile::tempdir().unwrap();
    for name in ["b.png", "a.png", "c.png"] {
        write_image(&dir.path().join(name), &f0.image).unwrap();
    }
    std::fs::write(dir.path().join("notes.txt"), "not an image").unwrap();
    let mut files = ImageFiles::open(&dir.path().to_string_lossy()).unwrap();
    let names: Vec<String> = files
        .files()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["a.png", "b.png", "c.png"]);
    let mut n = 0;
    while let Some(f) = files.next_frame().unwrap() {
        assert_eq!(f.width_px(), 640);
        n += 1;
    }
    assert_eq!(n, 3);
    let glob = format!("{}/[ab].png", dir.path().display());
    assert_eq!(expand_images(&glob).unwrap().len(), 2);
    match expand_images(&format!("{}/*.jpg", dir.path().display())) {
        Err(VisionError::NoImages { pattern }) => assert!(pattern.ends_with("*.jpg")),
        other => panic!("{other:?}"),
    }
    // a file that is not an image is one clear error naming it
    let mut bad = ImageFiles::from_files(vec![dir.path().join("notes.txt")]);
    match bad.next_frame() {
        Err(VisionError::Image { path, .. }) => assert!(path.ends_with("notes.txt")),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_missing_camera_is_one_clear_error() {
    use pickcell::vision::source::{Camera, CameraDevice};
    let dev = CameraDevice::Path("/dev/video-does-not-exist-77".into());
    match Camera::open(dev, 640, 480) {
        Err(VisionError::Camera { device, .. }) => {
            assert!(device.contains("video-does-not-exist-77"))
        }
        other => panic!("{other:?}"),
    }
}
