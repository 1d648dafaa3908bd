//! Snapshots the way an integrator makes them with a real camera: each part
//! alone on a black sheet at the middle of the table, long axis along table
//! +x, seen by the cell's own (tilted, distorted, noisy) simulated camera,
//! cut out 320x240 around it with its true centre at the picture's centre.
//! With `--axis`, each snapshot's axis is also written beside it
//! (`<class>.toml`), computed from the shipped calibration as
//! `sift-model --table-angle-deg 0` does.
//! Used to measure the U-Net refinement with such snapshots (docs/unet.md);
//! the shipped `models/sift/` snapshots come from an ideal camera instead.
//!
//!     cargo run --release --example scene_snapshots -- OUT_DIR [--axis]
//!
//! then point `localizer.sift_models` at OUT_DIR in a copy of the config.

use opencv::core::{Mat, Scalar, Size};
use opencv::imgproc;
use pickcell::config::CellConfig;
use pickcell::sim::camera::{SimCamera, Surface};
use pickcell::sim::world::{World, WorldObject};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::path::PathBuf::from(
        std::env::args()
            .nth(1)
            .ok_or("usage: scene_snapshots OUT_DIR")?,
    );
    std::fs::create_dir_all(&out)?;
    let with_axis = std::env::args().any(|a| a == "--axis");
    let cfg = CellConfig::default_cell()?;
    let map = pickcell::vision::calibration::TableMap::load(
        &cfg.camera.calibration,
        &cfg.camera.table_calibration,
    )?;
    let black = out.join("black-sheet.png.tmp.png");
    image::RgbImage::from_pixel(64, 64, image::Rgb([6, 6, 6])).save(&black)?;
    let mut cam = SimCamera::for_cell(&cfg, 1)?;
    cam.options.draw_arm = false;
    cam.set_surface(Surface::Picture(black.clone()))?;
    let ws = &cfg.workspace;
    for (ci, class) in cfg.classes.iter().enumerate() {
        let world = World {
            objects: vec![WorldObject {
                class: ci,
                x_cm: (ws.x_cm.min + ws.x_cm.max) / 2.0,
                y_cm: (ws.y_cm.min + ws.y_cm.max) / 2.0,
                z_cm: 0.0,
                angle_rad: 0.0,
                held: false,
            }],
        };
        let frame = cam.render(&world, None, 11 + ci as u64)?;
        let (c, a) = cam.true_object_px(&world, 0).ok_or("part out of view")?;
        // move the true centre onto the snapshot's centre ((w - 1) / 2, (h - 1) / 2)
        let m = Mat::from_slice_2d(&[[1.0, 0.0, 159.5 - c[0]], [0.0, 1.0, 119.5 - c[1]]])?;
        let mut snap = Mat::default();
        imgproc::warp_affine(
            &frame,
            &mut snap,
            &m,
            Size::new(320, 240),
            imgproc::INTER_LINEAR,
            opencv::core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )?;
        let p = out.join(format!("{}.png", class.name));
        opencv::imgcodecs::imwrite(&p.to_string_lossy(), &snap, &opencv::core::Vector::new())?;
        println!(
            "{}: true centre ({:.2}, {:.2}) px, true axis {:.3} deg in the frame",
            p.display(),
            c[0],
            c[1],
            a
        );
        let axis = if with_axis {
            pickcell::vision::sift::snapshot_axis_deg(&map, c, class.height_cm, 0.0, false)
        } else {
            None
        };
        pickcell::vision::sift::write_snapshot_axis(&p, axis, "examples/scene_snapshots")?;
        if let Some(ax) = axis {
            println!("  axis from the calibration: {ax:.3} deg");
        }
    }
    std::fs::remove_file(&black)?;
    Ok(())
}
