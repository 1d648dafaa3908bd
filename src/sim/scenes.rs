//! Training scenes from the simulated camera: `pickcell dataset generate`.
//! Random scenes of the cell's classes on the twin's table, rendered by the
//! true camera and labelled from the true poses, written in the dataset
//! format of [`crate::vision::dataset`]. It lives with the simulator, not in
//! `vision`, because it puts the two together.

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::arm::{ArmModel, Joints};
use crate::config::CellConfig;
use crate::sim::camera::vary::{CameraVariation, Recolour, draw_part};
use crate::sim::camera::{
    RenderOptions, SimCamera, Surface, SurfaceTransform, TrueCamera, scatter_clutter,
};
use crate::sim::world::{ScatterOptions, World};
use crate::vision::dataset::{
    DATASET_FORMAT, DatasetError, DatasetIndex, FrameEntry, FrameLabel, LabelObject,
    dataset_classes, io_err, scale_object, targets_dir_name, write_json,
};
use crate::vision::targets::{ChwImage, TargetCase, TargetObject, TargetSpec, render_target};
use crate::vision::unet::{ChannelOrder, resample_to_chw};
use crate::vision::{Frame, VisionError, canonical_end, label_angle_deg};
use opencv::core::MatTraitManual;

/// Options of [`generate_sim`].
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateOptions {
    /// output folder (created)
    pub out: PathBuf,
    /// frames to make
    pub count: usize,
    /// seed of the scenes, lighting and noise
    pub seed: u64,
    /// the target case rendered into `targets-case<N>/` (the other one can be
    /// rendered later with [`Dataset::render_targets`])
    pub case: TargetCase,
    /// stored image side (px)
    pub size: u32,
    /// target circle geometry (its case is replaced by `case`)
    pub target: TargetSpec,
    /// table surfaces, chosen at random per frame
    pub surfaces: Vec<Surface>,
    /// classes that may appear (indices into the config's classes)
    pub classes: Vec<usize>,
    /// at most this many objects a frame (at least 1)
    pub max_objects: usize,
    /// the true camera's seed (`TrueCamera::for_cell`)
    pub camera_seed: u64,
    /// draw the arm at its home pose (it may hide objects)
    pub arm: bool,
    /// also store the full-resolution camera frames in `frames/`
    pub keep_frames: bool,
    /// at most this many things that are not parts (coins, paper, tape,
    /// screws, cables) on the table, a number drawn per frame
    pub distractors: usize,
    /// the training variations of issue 18 ([`vary_scene`]): light and
    /// camera, parts unlike each other, the surface moved, parts covering
    /// each other or covered by clutter (with the visible share in the
    /// labels), the arm in view with its shadow, and scenes with no part
    pub vary: bool,
    /// each frame's table recoloured ([`Recolour`]: channels swapped,
    /// saturation, inverted tones), drawn from the frame's own seed so that
    /// the rest of the scenes is what it is without it
    pub recolour_tables: bool,
}

/// With `vary`: share of frames with no part at all.
pub const VARY_EMPTY: f64 = 0.05;
/// With `vary`: share of frames with a part laid over another.
pub const VARY_STACKED: f64 = 0.3;
/// With `vary`: share of frames with clutter lying over the parts.
pub const VARY_COVERED: f64 = 0.3;
/// With `vary`: share of frames with the arm over the table.
pub const VARY_ARM: f64 = 0.25;

/// The `pickcell dataset generate` command line (without `--out`) that
/// repeats `opts`, every option spelt out. `None` when the options have no
/// command line: pictures from several folders, or pictures mixed with
/// procedural surfaces, or a class index outside the config.
pub fn generate_command(cfg: &CellConfig, opts: &GenerateOptions) -> Option<String> {
    let pictures: Vec<&Path> = opts
        .surfaces
        .iter()
        .filter_map(|s| match s {
            Surface::Picture(p) => Some(p.as_path()),
            _ => None,
        })
        .collect();
    let surfaces = if pictures.is_empty() {
        let names: Vec<String> = opts.surfaces.iter().map(Surface::name).collect();
        format!("--surfaces {}", names.join(","))
    } else {
        let dir = pictures[0].parent()?;
        if pictures.len() != opts.surfaces.len() || pictures.iter().any(|p| p.parent() != Some(dir))
        {
            return None;
        }
        format!("--backgrounds {}", dir.display())
    };
    let classes = opts
        .classes
        .iter()
        .map(|&i| cfg.classes.get(i).map(|c| c.name.as_str()))
        .collect::<Option<Vec<_>>>()?
        .join(",");
    let t = &opts.target;
    let mut cmd = format!(
        "pickcell dataset generate --count {} --seed {} --case {} --size {} {surfaces} \
         --classes {classes} --max-objects {} --camera-seed {} --big-radius {} \
         --small-radius {} --end-fraction {}",
        opts.count,
        opts.seed,
        opts.case.number(),
        opts.size,
        opts.max_objects,
        opts.camera_seed,
        t.big_radius_px,
        t.small_radius_px,
        t.end_fraction,
    );
    if opts.arm {
        cmd.push_str(" --arm");
    }
    if opts.keep_frames {
        cmd.push_str(" --keep-frames");
    }
    if opts.distractors > 0 {
        cmd.push_str(&format!(" --distractors {}", opts.distractors));
    }
    if opts.vary {
        cmd.push_str(" --vary");
    }
    if opts.recolour_tables {
        cmd.push_str(" --recolour-tables");
    }
    Some(cmd)
}

/// Draw one training scene's variations (issue 18) onto `camera` and
/// `world`: each part a little unlike its class, the table's surface moved
/// under the workspace, sometimes a part laid over another, clutter over
/// the parts, or the arm over the table with its shadow. Returns the arm's
/// pose when it is in the scene.
pub fn vary_scene<R: Rng>(
    cfg: &CellConfig,
    classes: &[usize],
    camera: &mut SimCamera,
    world: &mut World,
    rng: &mut R,
    frame_seed: u64,
) -> Option<Joints> {
    if rng.gen_bool(VARY_STACKED) && !world.objects.is_empty() && !classes.is_empty() {
        // a part laid across another, its bottom on the other's top
        let under = world.objects[rng.gen_range(0..world.objects.len())].clone();
        let class = classes[rng.gen_range(0..classes.len())];
        let (reach, height) = cfg
            .classes
            .get(under.class)
            .map_or((1.0, 0.0), |c| (c.length_cm / 2.0, c.height_cm));
        let (dx, dy) = (rng.gen_range(-reach..reach), rng.gen_range(-reach..reach));
        world.objects.push(crate::sim::world::WorldObject {
            class,
            x_cm: under.x_cm + dx,
            y_cm: under.y_cm + dy,
            z_cm: under.z_cm + height,
            angle_rad: rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI),
            held: false,
        });
    }
    camera.options.parts = world.objects.iter().map(|_| draw_part(rng)).collect();
    camera.options.surface_transform = Some(SurfaceTransform {
        scale: rng.gen_range(0.6..1.6),
        angle_rad: rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI),
        offset_cm: [rng.gen_range(-20.0..20.0), rng.gen_range(-20.0..20.0)],
        recolour: None,
    });
    camera.options.cover = if rng.gen_bool(VARY_COVERED) {
        // clutter dropped over the parts: a piece or two near each of some parts
        let mut pieces = scatter_clutter(cfg, rng.gen_range(1..=3), frame_seed ^ 0xc0fe);
        for p in &mut pieces {
            if let Some(o) = world
                .objects
                .get(rng.gen_range(0..world.objects.len().max(1)))
            {
                p.x_cm = o.x_cm + rng.gen_range(-2.5..2.5);
                p.y_cm = o.y_cm + rng.gen_range(-2.5..2.5);
            }
        }
        pieces
    } else {
        Vec::new()
    };
    camera.options.arm_shadow = true;
    if !rng.gen_bool(VARY_ARM) {
        camera.options.draw_arm = false;
        return None;
    }
    camera.options.draw_arm = true;
    let arm = ArmModel::from_config(cfg);
    let lim = &cfg.limits;
    for _ in 0..50 {
        let r =
            |rng: &mut R, k: usize| rng.gen_range(lim.rotary_rad[k].min..=lim.rotary_rad[k].max);
        let j = Joints {
            base_rad: r(rng, 0),
            shoulder_rad: r(rng, 1),
            elbow_rad: r(rng, 2),
            wrist_rad: r(rng, 3),
            gripper_cm: rng.gen_range(lim.gripper_cm.min..=lim.gripper_cm.max),
        };
        // above the table and its parts (the base column stands on it)
        if arm
            .body_capsules(&j)
            .iter()
            .skip(1)
            .all(|(a, b, r)| a.z - r > 1.5 && b.z - r > 1.5)
        {
            return Some(j);
        }
    }
    camera.options.draw_arm = false;
    None
}

/// Generate a dataset from the simulated camera: random scenes of up to
/// `max_objects` objects on the given surfaces, each frame resampled to
/// `size` x `size` by [`resample_to_chw`] (as the localizer does), with its
/// label (true poses projected by the true camera) and its target image.
/// `progress` is called after each frame with the number done.
pub fn generate_sim(
    cfg: &CellConfig,
    opts: &GenerateOptions,
    progress: &mut dyn FnMut(usize),
) -> Result<DatasetIndex, DatasetError> {
    let render_err = |reason: String| DatasetError::Render { reason };
    if opts.surfaces.is_empty() || opts.classes.is_empty() || opts.size < 16 {
        return Err(render_err(
            "need at least one surface, one class and a size of 16 px or more".into(),
        ));
    }
    let mut camera =
        SimCamera::for_cell(cfg, opts.camera_seed).map_err(|e| render_err(e.to_string()))?;
    camera.options.draw_arm = opts.arm;
    let (fw, fh) = (camera.truth.width_px, camera.truth.height_px);
    let size = opts.size as usize;
    let spec = TargetSpec {
        case: opts.case,
        ..opts.target
    };
    let classes = dataset_classes(cfg);
    let colours: Vec<[u8; 3]> = classes.iter().map(|c| c.colour).collect();
    let mut subs = vec![
        "images".to_string(),
        "labels".into(),
        targets_dir_name(opts.case),
    ];
    if opts.keep_frames {
        subs.push("frames".into());
    }
    for sub in &subs {
        let d = opts.out.join(sub);
        std::fs::create_dir_all(&d).map_err(|e| io_err(&d, e))?;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let home = cfg.home;
    let mut frames = Vec::with_capacity(opts.count);
    let mut used_surfaces: Vec<String> = Vec::new();
    for i in 0..opts.count {
        let surface = opts.surfaces[rng.gen_range(0..opts.surfaces.len())].clone();
        let name = surface.name();
        if !used_surfaces.contains(&name) {
            used_surfaces.push(name);
        }
        // a picture is loaded once for a run of scenes on it
        if camera.options.surface != surface {
            camera
                .set_surface(surface)
                .map_err(|e| render_err(e.to_string()))?;
        }
        let empty = opts.vary && rng.gen_bool(VARY_EMPTY);
        let scatter = ScatterOptions {
            count: if empty {
                0
            } else {
                rng.gen_range(1..=opts.max_objects.max(1))
            },
            classes: opts.classes.clone(),
            ..ScatterOptions::default()
        };
        let mut world = World::scatter(cfg, &scatter, &mut rng);
        let frame_seed = crate::sim::camera::frame_seed(opts.seed, i as u64);
        camera.options.clutter = if opts.distractors > 0 {
            let n = rng.gen_range(0..=opts.distractors);
            scatter_clutter(cfg, n, frame_seed)
        } else {
            Vec::new()
        };
        let arm = if opts.vary {
            vary_scene(
                cfg,
                &opts.classes,
                &mut camera,
                &mut world,
                &mut rng,
                frame_seed,
            )
        } else {
            opts.arm.then_some(home)
        };
        if opts.recolour_tables {
            let mut own = ChaCha8Rng::seed_from_u64(frame_seed ^ 0x7ab1_e5c0_10e5_0000);
            let t = camera
                .options
                .surface_transform
                .get_or_insert_with(SurfaceTransform::identity);
            t.recolour = Some(Recolour::draw(&mut own));
        }
        let mut mat = camera
            .render(&world, arm.as_ref(), frame_seed)
            .map_err(|e| render_err(e.to_string()))?;
        let visible = if opts.vary {
            Some(camera.visible_fractions(&world, arm.as_ref()))
        } else {
            None
        };
        if opts.vary {
            let v = CameraVariation::draw(&mut rng, fw as usize, fh as usize);
            let bytes = mat
                .data_bytes_mut()
                .map_err(|e| render_err(e.to_string()))?;
            v.apply(bytes, fw as usize, fh as usize, frame_seed);
        }
        let frame = Frame::new(mat, i as u64, 0.0, "sim").map_err(|e| render_err(e.to_string()))?;
        let bgr = frame.bgr_bytes().map_err(|e| render_err(e.to_string()))?;
        let frame_rel = if opts.keep_frames {
            let rel = format!("frames/{i:06}.png");
            let path = opts.out.join(&rel);
            let rgb: Vec<u8> = bgr.chunks(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
            image::RgbImage::from_raw(fw, fh, rgb)
                .ok_or_else(|| render_err("frame size mismatch".into()))?
                .save(&path)
                .map_err(|e| DatasetError::Image {
                    path: path.clone(),
                    reason: e.to_string(),
                })?;
            Some(rel)
        } else {
            None
        };
        let chw = resample_to_chw(
            &bgr,
            fw as usize,
            fh as usize,
            ChannelOrder::Bgr,
            size,
            size,
        )
        .map_err(|e| render_err(e.to_string()))?;
        let img = ChwImage {
            width: size,
            height: size,
            data: chw,
        };
        let mut objects = Vec::new();
        for (k, o) in world.objects.iter().enumerate() {
            let Some(class) = cfg.classes.get(o.class) else {
                continue;
            };
            let z = o.z_cm + class.height_cm;
            let (s, c) = o.angle_rad.sin_cos();
            let scale = camera.options.parts.get(k).map_or(1.0, |v| v.scale);
            let hl = class.length_cm / 2.0 * scale;
            let seen = visible.as_ref().and_then(|v| v.get(k).copied());
            if seen == Some(0.0) {
                // wholly hidden or out of the frame: not in the picture
                continue;
            }
            let p = |k: f64| {
                camera
                    .truth
                    .project([o.x_cm + k * hl * c, o.y_cm + k * hl * s, z])
            };
            let (Some(cp), Some(ep), Some(op)) = (p(0.0), p(1.0), p(-1.0)) else {
                continue;
            };
            let end = canonical_end(class.symmetry_rad.to_degrees(), ep, op);
            let raw = LabelObject {
                class: class.name.clone(),
                center_px: cp,
                end_px: end,
                angle_deg: label_angle_deg(cp, end),
                visible: seen,
            };
            objects.push(scale_object(&raw, [fw, fh], [opts.size, opts.size]));
        }
        let stem = format!("{i:06}");
        let label = FrameLabel {
            image: format!("images/{stem}.png"),
            width: opts.size,
            height: opts.size,
            objects,
        };
        let img_path = opts.out.join(&label.image);
        img.to_rgb8()
            .save(&img_path)
            .map_err(|e| DatasetError::Image {
                path: img_path.clone(),
                reason: e.to_string(),
            })?;
        let objs: Vec<TargetObject> = label
            .objects
            .iter()
            .filter_map(|o| {
                Some(TargetObject {
                    class: classes.iter().position(|c| c.name == o.class)?,
                    center_px: o.center_px,
                    end_px: o.end_px,
                })
            })
            .collect();
        let target = render_target(size, size, &spec, &colours, &objs);
        let t_path = opts
            .out
            .join(targets_dir_name(opts.case))
            .join(format!("{stem}.png"));
        target
            .to_rgb8()
            .save(&t_path)
            .map_err(|e| DatasetError::Image {
                path: t_path.clone(),
                reason: e.to_string(),
            })?;
        let label_rel = format!("labels/{stem}.json");
        write_json(&opts.out.join(&label_rel), &label)?;
        frames.push(FrameEntry {
            image: label.image.clone(),
            label: label_rel,
            frame: frame_rel,
        });
        progress(i + 1);
    }
    let index = DatasetIndex {
        format: DATASET_FORMAT.into(),
        source: "sim".into(),
        size: opts.size,
        seed: Some(opts.seed),
        backgrounds: used_surfaces,
        classes,
        target: spec,
        frames,
        command: generate_command(cfg, opts),
    };
    write_json(&opts.out.join("dataset.json"), &index)?;
    Ok(index)
}
/// Snapshot size of the SIFT paper (px).
pub const SNAP_W: u32 = 320;
pub const SNAP_H: u32 = 240;

/// The SIFT paper's snapshot: the object alone on black, seen straight from
/// above by an ideal camera with the scene camera's scale, centred, long axis along +u.
pub fn render_snapshot(
    cfg: &CellConfig,
    scene: &TrueCamera,
    class: usize,
    noise_sigma: f64,
) -> Result<opencv::core::Mat, VisionError> {
    let c = &cfg.classes[class];
    let ws = &cfg.workspace;
    let (x0, y0) = (
        (ws.x_cm.min + ws.x_cm.max) / 2.0,
        (ws.y_cm.min + ws.y_cm.max) / 2.0,
    );
    let height = scene.position_cm[2] - c.height_cm;
    let snap = TrueCamera {
        width_px: SNAP_W,
        height_px: SNAP_H,
        fx: scene.fx,
        fy: scene.fy,
        cx: (SNAP_W as f64 - 1.0) / 2.0,
        cy: (SNAP_H as f64 - 1.0) / 2.0,
        dist: [0.0; 5],
        position_cm: [x0, y0, c.height_cm + height],
        rotation: [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
    };
    let options = RenderOptions {
        black_background: true,
        lighting_change: false,
        shadows: false,
        draw_arm: false,
        noise_sigma: noise_sigma.min(1.0),
        ..RenderOptions::default()
    };
    let cam = SimCamera::new(cfg, snap, options)?;
    let world = World {
        objects: vec![crate::sim::world::WorldObject {
            class,
            x_cm: x0,
            y_cm: y0,
            z_cm: 0.0,
            angle_rad: 0.0,
            held: false,
        }],
    };
    cam.render(&world, None, 7)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{MatTraitConst, Vec3b};

    #[test]
    fn a_snapshot_is_the_part_alone_on_black_centred_long_axis_along_u() {
        let cfg = CellConfig::default_cell().unwrap();
        let scene = TrueCamera::for_cell(&cfg, 1);
        let class = (0..cfg.classes.len())
            .max_by(|&a, &b| {
                let r = |i: usize| cfg.classes[i].length_cm / cfg.classes[i].width_cm;
                r(a).total_cmp(&r(b))
            })
            .unwrap();
        let m = render_snapshot(&cfg, &scene, class, 0.0).unwrap();
        assert_eq!((m.cols(), m.rows()), (SNAP_W as i32, SNAP_H as i32));
        // the lit pixels' extent: centred, wider along u than along v
        let (mut u0, mut u1, mut v0, mut v1) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
        for v in 0..m.rows() {
            for u in 0..m.cols() {
                let p = m.at_2d::<Vec3b>(v, u).unwrap();
                if p.0.iter().any(|&c| c > 40) {
                    (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
                }
            }
        }
        assert!(u1 > u0 && v1 > v0, "nothing drawn");
        assert!(
            u0 > 0 && v0 > 0 && u1 < m.cols() - 1 && v1 < m.rows() - 1,
            "the part is cut"
        );
        let (cu, cv) = (f64::from(u0 + u1) / 2.0, f64::from(v0 + v1) / 2.0);
        assert!(
            (cu - 159.5).abs() < 3.0 && (cv - 119.5).abs() < 3.0,
            "centre ({cu}, {cv})"
        );
        assert!(
            u1 - u0 > v1 - v0,
            "long axis along u: {}x{}",
            u1 - u0,
            v1 - v0
        );
    }
}
