//! The simulated camera: renders the simulated world (table surface, objects
//! at their true poses, the arm where it stands) through a pinhole camera with
//! lens distortion, from a slightly tilted pose above the table.
//!
//! Its TRUE intrinsics, distortion and pose live in [`TrueCamera`], which only
//! the simulator and ground-truth code (tests, evaluation) may read; the
//! controller learns the camera from calibration files made by
//! `pickcell calibrate` from rendered chessboard pictures, as on a real cell.
//!
//! Rendering is ray casting per pixel (rays precomputed once by undistorting
//! each pixel centre), deterministic given the world, the arm and a frame seed.
//! Effects: six procedural table surfaces (or pictures from a folder), textured
//! object tops (procedural, deterministic per class, so SIFT has features),
//! Lambert shading of tops and sides, soft shadows, specular highlights on the
//! metal parts, lighting changes between frames, vignetting, sensor noise and
//! optional blur.
//!
//! The parts: [`model`] is the true camera (and the calibration boards'
//! poses), [`looks`] the table surfaces and the parts' textures, [`frames`]
//! the camera as a frame source; this file is the renderer.

pub mod clutter;
mod frames;
mod looks;
mod model;
pub mod vary;

pub use clutter::{Clutter, ClutterKind, scatter_clutter};
pub use frames::{SimFrames, frame_seed};
pub use looks::Surface;
pub use model::{BoardPose, TrueCamera};

use looks::{Look, hash01, load_picture, make_look, rgb, sample, smoothstep, value_noise};

use std::f64::consts::PI;
use std::sync::{Arc, Mutex};

use nalgebra::{Rotation3, Vector3};
use opencv::core::{Mat, MatTraitManual, Scalar};
use opencv::imgproc;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::arm::{ArmModel, Joints};
use crate::config::CellConfig;
use crate::sim::world::World;
use crate::vision::{VisionError, angle_of_px};

/// Rendering options; `Default` is a realistic cell.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    pub surface: Surface,
    /// vary light strength and direction from frame to frame
    pub lighting_change: bool,
    /// soft shadows of the objects on the table
    pub shadows: bool,
    /// sensor noise, standard deviation in grey levels (0 - 255)
    pub noise_sigma: f64,
    /// Gaussian blur sigma in px (0 = none)
    pub blur_sigma_px: f64,
    /// draw the arm
    pub draw_arm: bool,
    /// black background instead of the table (the SIFT paper's model snapshots)
    pub black_background: bool,
    /// flat things on the table that are not parts ([`clutter`]), drawn
    /// over the surface, the later over the earlier
    pub clutter: Vec<Clutter>,
    /// flat things lying over the parts (a paper scrap, a cable across
    /// them), drawn just above the tallest part: training scenes of parts
    /// covered by clutter
    pub cover: Vec<Clutter>,
    /// per world object, by index: how this one part differs from its
    /// class's look (size, print, wear); objects past the end are nominal
    pub parts: Vec<PartVariation>,
    /// the table surface turned, scaled and shifted under the workspace
    pub surface_transform: Option<SurfaceTransform>,
    /// the arm casts a shadow on the table
    pub arm_shadow: bool,
}

/// How one part differs from its class's nominal look.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PartVariation {
    /// length and width over the class's (1: nominal)
    pub scale: f64,
    /// per channel (RGB) gain of the top's print
    pub tint: [f32; 3],
    /// share of the top scuffed (0: new)
    pub wear: f32,
    /// where the scuffs are
    pub seed: u64,
}

impl Default for PartVariation {
    fn default() -> Self {
        PartVariation {
            scale: 1.0,
            tint: [1.0; 3],
            wear: 0.0,
            seed: 0,
        }
    }
}

/// The table surface under the workspace, moved: a table point `p` shows
/// the surface at `scale * R(angle) * p + offset`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceTransform {
    pub scale: f64,
    pub angle_rad: f64,
    pub offset_cm: [f64; 2],
    /// the surface's colours changed too (not the clutter's)
    pub recolour: Option<vary::Recolour>,
}

impl SurfaceTransform {
    /// The surface as it is.
    pub fn identity() -> SurfaceTransform {
        SurfaceTransform {
            scale: 1.0,
            angle_rad: 0.0,
            offset_cm: [0.0, 0.0],
            recolour: None,
        }
    }
}

/// Height of the cover over the tallest part (cm).
const COVER_ABOVE_CM: f64 = 0.05;

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            surface: Surface::PlasticPlate,
            lighting_change: true,
            shadows: true,
            noise_sigma: 2.0,
            blur_sigma_px: 0.0,
            draw_arm: true,
            black_background: false,
            clutter: Vec::new(),
            cover: Vec::new(),
            parts: Vec::new(),
            surface_transform: None,
            arm_shadow: false,
        }
    }
}

/// The simulated camera: true camera, scene looks, options.
pub struct SimCamera {
    pub truth: TrueCamera,
    pub options: RenderOptions,
    cfg: CellConfig,
    arm: ArmModel,
    /// per pixel: ray direction in the table frame
    rays: Vec<[f64; 3]>,
    looks: Vec<Look>,
    picture: Option<(Vec<[f32; 3]>, usize, usize)>,
    /// per pixel: the colour of the table where the pixel's ray meets it,
    /// for the surface it was made for (the table never moves under the
    /// camera; only its light changes from frame to frame)
    table_colours: Mutex<Option<TableColours>>,
}

/// What the table's colours depend on.
#[derive(Debug)]
struct TableKey {
    surface: Surface,
    transform: Option<SurfaceTransform>,
    clutter: Vec<Clutter>,
}

/// The table's colour at each pixel, and what it was made for.
struct TableColours {
    key: TableKey,
    colours: Arc<Vec<[f32; 3]>>,
}

impl std::fmt::Debug for SimCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimCamera")
            .field("truth", &self.truth)
            .field("options", &self.options)
            .finish()
    }
}

/// Lighting of one frame.
#[derive(Debug, Clone, Copy)]
struct Light {
    /// unit vector towards the light (table frame)
    dir: Vector3<f64>,
    gain: f64,
    ambient: f64,
}

/// Per-object data prepared for one frame.
struct Prepared<'a> {
    /// index in the world's objects
    index: usize,
    c: Vector3<f64>,
    cos: f64,
    sin: f64,
    hl: f64,
    hw: f64,
    z0: f64,
    z1: f64,
    look: &'a Look,
    var: PartVariation,
    bbox: [i32; 4],
}

impl Prepared<'_> {
    /// Where the ray `o + t d` first meets this part's box: `t`, the axis
    /// of the face it enters (2: the top), the hit in the part's frame and
    /// the sign of the face's outward normal along that axis.
    fn hit(&self, o: Vector3<f64>, d: Vector3<f64>) -> Option<(f64, usize, [f64; 2], f64)> {
        let ox = o.x - self.c.x;
        let oy = o.y - self.c.y;
        let lo = [
            self.cos * ox + self.sin * oy,
            -self.sin * ox + self.cos * oy,
            o.z,
        ];
        let ld = [
            self.cos * d.x + self.sin * d.y,
            -self.sin * d.x + self.cos * d.y,
            d.z,
        ];
        let lo_b = [-self.hl, -self.hw, self.z0];
        let hi_b = [self.hl, self.hw, self.z1];
        let mut t0 = 0.0f64;
        let mut t1 = f64::INFINITY;
        let mut axis = 0usize;
        for k in 0..3 {
            if ld[k].abs() < 1e-12 {
                if lo[k] < lo_b[k] || lo[k] > hi_b[k] {
                    return None;
                }
                continue;
            }
            let ta = (lo_b[k] - lo[k]) / ld[k];
            let tb = (hi_b[k] - lo[k]) / ld[k];
            let (tn, tf) = if ta < tb { (ta, tb) } else { (tb, ta) };
            if tn > t0 {
                t0 = tn;
                axis = k;
            }
            t1 = t1.min(tf);
            if t0 > t1 {
                return None;
            }
        }
        let sgn = if ld[axis] > 0.0 { -1.0 } else { 1.0 };
        Some((t0, axis, [lo[0] + ld[0] * t0, lo[1] + ld[1] * t0], sgn))
    }
}

/// A capsule of the arm (table frame, cm).
struct Capsule {
    a: Vector3<f64>,
    b: Vector3<f64>,
    r: f64,
    bbox: [i32; 4],
    /// painted colour (RGB 0..1); `None`: the arm's dark plastic
    paint: Option<[f32; 3]>,
}

impl SimCamera {
    /// A simulated camera with the true camera `truth`.
    pub fn new(
        cfg: &CellConfig,
        truth: TrueCamera,
        options: RenderOptions,
    ) -> Result<SimCamera, VisionError> {
        let (w, h) = (truth.width_px as usize, truth.height_px as usize);
        let r_wc = truth.r_wc();
        let mut rays = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let (x, y) = truth.undistort_px(u as f64, v as f64);
                let d = r_wc * Vector3::new(x, y, 1.0);
                rays.push([d.x, d.y, d.z]);
            }
        }
        let looks = cfg
            .classes
            .iter()
            .map(|c| make_look(&c.name, c.length_cm, c.width_cm))
            .collect::<Result<Vec<_>, _>>()?;
        let picture = match &options.surface {
            Surface::Picture(p) => Some(load_picture(p)?),
            _ => None,
        };
        Ok(SimCamera {
            truth,
            options,
            cfg: cfg.clone(),
            arm: ArmModel::from_config(cfg),
            rays,
            looks,
            picture,
            table_colours: Mutex::new(None),
        })
    }

    /// The default simulated camera of a cell (true camera from `seed`).
    pub fn for_cell(cfg: &CellConfig, seed: u64) -> Result<SimCamera, VisionError> {
        SimCamera::new(
            cfg,
            TrueCamera::for_cell(cfg, seed),
            RenderOptions::default(),
        )
    }

    /// The same camera read out at `scale` of its size
    /// ([`TrueCamera::scaled`]), with the same options.
    pub fn scaled(&self, scale: f64) -> Result<SimCamera, VisionError> {
        SimCamera::new(&self.cfg, self.truth.scaled(scale), self.options.clone())
    }

    /// Change the table surface (a picture is loaded now).
    pub fn set_surface(&mut self, surface: Surface) -> Result<(), VisionError> {
        self.picture = match &surface {
            Surface::Picture(p) => Some(load_picture(p)?),
            _ => None,
        };
        self.options.surface = surface;
        *self
            .table_colours
            .get_mut()
            .unwrap_or_else(|p| p.into_inner()) = None;
        Ok(())
    }

    /// The table's colour at each pixel (black where a ray misses the
    /// table), made on first use and again when the surface, its transform
    /// or the clutter has changed.
    fn table_colours(&self) -> Arc<Vec<[f32; 3]>> {
        let o = &self.options;
        let mut slot = self.table_colours.lock().unwrap_or_else(|p| p.into_inner());
        // compared in place: a frame that finds them made copies nothing
        if let Some(t) = slot.as_ref()
            && t.key.surface == o.surface
            && t.key.transform == o.surface_transform
            && t.key.clutter == o.clutter
        {
            return t.colours.clone();
        }
        let key = TableKey {
            surface: o.surface.clone(),
            transform: o.surface_transform,
            clutter: o.clutter.clone(),
        };
        let (w, h) = (self.truth.width_px as usize, self.truth.height_px as usize);
        let o = self.truth.centre();
        let mut colours = vec![[0.0f32; 3]; w * h];
        run_bands(&mut colours, w, h, &|v0: usize, rows: &mut [[f32; 3]]| {
            for (i, c) in rows.iter_mut().enumerate() {
                let d = self.rays[v0 * w + i];
                if d[2] < 0.0 {
                    let t = -o.z / d[2];
                    *c = self.surface_at(o.x + d[0] * t, o.y + d[1] * t);
                }
            }
        });
        let colours = Arc::new(colours);
        *slot = Some(TableColours {
            key,
            colours: colours.clone(),
        });
        colours
    }

    /// TRUE pixel centre `[u, v]` and long-axis angle (deg, image convention)
    /// of the top face of world object `i`. Ground truth only.
    pub fn true_object_px(&self, world: &World, i: usize) -> Option<([f64; 2], f64)> {
        let o = world.objects.get(i)?;
        let class = self.cfg.classes.get(o.class)?;
        let z = o.z_cm + class.height_cm;
        let c = self.truth.project([o.x_cm, o.y_cm, z])?;
        let d = 0.5;
        let a = self.truth.project([
            o.x_cm + d * o.angle_rad.cos(),
            o.y_cm + d * o.angle_rad.sin(),
            z,
        ])?;
        let b = self.truth.project([
            o.x_cm - d * o.angle_rad.cos(),
            o.y_cm - d * o.angle_rad.sin(),
            z,
        ])?;
        Some((c, angle_of_px(a[0] - b[0], a[1] - b[1])))
    }

    fn light(&self, frame_seed: u64) -> Light {
        if !self.options.lighting_change {
            return Light {
                dir: Vector3::new(-0.3, 0.4, 0.866).normalize(),
                gain: 1.0,
                ambient: 0.45,
            };
        }
        let mut rng = ChaCha8Rng::seed_from_u64(frame_seed ^ 0x11_9e7);
        let az = rng.gen_range(-PI..PI);
        let el = rng.gen_range(50.0..75.0_f64).to_radians();
        Light {
            dir: Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()),
            gain: rng.gen_range(0.8..1.15),
            ambient: rng.gen_range(0.35..0.55),
        }
    }

    fn bbox_of(&self, pts: &[[f64; 3]], margin: i32) -> [i32; 4] {
        let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in pts {
            match self.truth.project(*p) {
                Some([u, v]) => {
                    u0 = u0.min(u);
                    v0 = v0.min(v);
                    u1 = u1.max(u);
                    v1 = v1.max(v);
                }
                None => {
                    return [
                        0,
                        0,
                        self.truth.width_px as i32,
                        self.truth.height_px as i32,
                    ];
                }
            }
        }
        // points near the camera's plane project far out: `as` saturates,
        // and so must the margin
        [
            (u0.floor() as i32).saturating_sub(margin),
            (v0.floor() as i32).saturating_sub(margin),
            (u1.ceil() as i32).saturating_add(margin),
            (v1.ceil() as i32).saturating_add(margin),
        ]
    }

    fn capsules(&self, j: &Joints) -> Vec<Capsule> {
        let mut segs = self.arm.body_capsules(j);
        let mut paints = vec![None; segs.len()];
        // the gripper marker: a painted ball (a capsule of zero length)
        let mk = &self.cfg.marker;
        let m = self.arm.marker_table(j, mk.offset_cm);
        let m = Vector3::new(m[0], m[1], m[2]);
        segs.push((m, m, mk.radius_cm));
        paints.push(Some(rgb(mk.colour[0], mk.colour[1], mk.colour[2])));
        if let Some(f) = mk.finger {
            let p = self.arm.finger_marker_table(j, f.radius_cm);
            let p = Vector3::new(p[0], p[1], p[2]);
            segs.push((p, p, f.radius_cm));
            paints.push(Some(rgb(f.colour[0], f.colour[1], f.colour[2])));
        }
        segs.into_iter()
            .zip(paints)
            .map(|((a, b, r), paint)| {
                let mut corners = Vec::new();
                for e in [a, b] {
                    for dx in [-r, r] {
                        for dy in [-r, r] {
                            for dz in [-r, r] {
                                corners.push([e.x + dx, e.y + dy, (e.z + dz).max(0.0)]);
                            }
                        }
                    }
                }
                Capsule {
                    a,
                    b,
                    r,
                    bbox: self.bbox_of(&corners, 2),
                    paint,
                }
            })
            .collect()
    }

    /// Colour of the table at a table point (RGB 0..1, unlit): the clutter
    /// on it, else its surface.
    fn surface_at(&self, x: f64, y: f64) -> [f32; 3] {
        let (sx, sy) = match &self.options.surface_transform {
            Some(t) => {
                let (s, c) = t.angle_rad.sin_cos();
                (
                    t.scale * (c * x - s * y) + t.offset_cm[0],
                    t.scale * (s * x + c * y) + t.offset_cm[1],
                )
            }
            None => (x, y),
        };
        self.options
            .clutter
            .iter()
            .rev()
            .find_map(|c| c.colour_at(x, y))
            .unwrap_or_else(|| {
                let c = self.bare_surface_at(sx, sy);
                match self.options.surface_transform.and_then(|t| t.recolour) {
                    Some(r) => r.apply(c),
                    None => c,
                }
            })
    }

    /// Height of the clutter lying over the parts (cm).
    fn cover_z(&self, prepared: &[Prepared]) -> f64 {
        prepared.iter().map(|p| p.z1).fold(0.0, f64::max) + COVER_ABOVE_CM
    }

    /// Colour of the table surface itself at a table point.
    fn bare_surface_at(&self, x: f64, y: f64) -> [f32; 3] {
        match &self.options.surface {
            Surface::PlasticPlate => {
                let n = value_noise(x * 0.4, y * 0.4, 1) * 0.05
                    + value_noise(x * 6.0, y * 6.0, 2) * 0.03;
                let g = 0.74 + n;
                [g, g, g * 0.98]
            }
            Surface::AntiSlipGrey => {
                let k = 2.0 * PI / 0.6;
                let s = ((x + y) * k).sin() * ((x - y) * k).sin();
                let bump = smoothstep(0.3, 0.7, s) as f32;
                let n = value_noise(x * 8.0, y * 8.0, 3) * 0.04;
                let g = 0.22 + 0.12 * bump + n;
                [g, g, g]
            }
            Surface::AntiSlipGreen => {
                let fx = (x / 0.5).fract() - 0.5;
                let fy = (y / 0.5).fract() - 0.5;
                let d = (fx * fx + fy * fy).sqrt();
                let dot = 1.0 - smoothstep(0.15, 0.22, d) as f32;
                let n = value_noise(x * 5.0, y * 5.0, 4) * 0.04;
                [
                    0.12 + 0.05 * dot + n,
                    0.38 + 0.12 * dot + n,
                    0.26 + 0.06 * dot + n,
                ]
            }
            Surface::WoodenSlats => {
                let slat = (y / 3.0).floor();
                let fy = y / 3.0 - slat;
                let gap = smoothstep(0.0, 0.04, fy.min(1.0 - fy)) as f32;
                let tint = hash01(slat as i64, 0, 5) * 0.12;
                let grain = ((y * 9.0 + value_noise(x * 0.3, slat, 6) as f64 * 6.0).sin() * 0.5
                    + 0.5) as f32;
                let base = [0.72 + tint, 0.52 + tint * 0.8, 0.32 + tint * 0.5];
                let k = (0.88 + 0.12 * grain) * (0.25 + 0.75 * gap);
                [base[0] * k, base[1] * k, base[2] * k]
            }
            Surface::OldDesk => {
                let grain = (((x * 3.0 + value_noise(x * 0.2, y * 0.8, 7) as f64 * 8.0).sin())
                    * 0.5
                    + 0.5) as f32;
                let stain = value_noise(x * 0.15, y * 0.15, 8) * 0.15;
                // scratches: thin bright lines in random directions
                let cell = ((x / 4.0).floor() as i64, (y / 4.0).floor() as i64);
                let a = hash01(cell.0, cell.1, 9) as f64 * PI;
                let off = hash01(cell.0, cell.1, 10) as f64 * 4.0;
                let dist = ((x * a.sin() - y * a.cos()) - off).rem_euclid(4.0);
                let scratch = (1.0 - smoothstep(0.0, 0.03, dist)) as f32 * 0.15;
                [
                    0.45 + 0.08 * grain - stain + scratch,
                    0.30 + 0.05 * grain - stain * 0.8 + scratch,
                    0.18 + 0.03 * grain - stain * 0.5 + scratch,
                ]
            }
            Surface::Carpet => {
                let n1 = value_noise(x * 20.0, y * 20.0, 11);
                let n2 = value_noise(x * 1.0, y * 1.0, 12);
                let g = 0.25 + 0.15 * n1 + 0.05 * n2;
                [g * 0.8, g * 0.85, g * 1.1]
            }
            Surface::Picture(_) => match &self.picture {
                Some((px, w, h)) => {
                    let ws = &self.cfg.workspace;
                    let s = ((x - ws.x_cm.min) / (ws.x_cm.max - ws.x_cm.min)).rem_euclid(1.0);
                    let t = ((ws.y_cm.max - y) / (ws.y_cm.max - ws.y_cm.min)).rem_euclid(1.0);
                    sample(px, *w, *h, s * (*w as f64 - 1.0), t * (*h as f64 - 1.0))
                }
                None => [0.5, 0.5, 0.5],
            },
        }
    }

    /// The world's parts, ready to be hit by rays.
    fn prepare(&self, world: &World) -> Vec<Prepared<'_>> {
        world
            .objects
            .iter()
            .enumerate()
            .filter_map(|(i, ob)| {
                let class = self.cfg.classes.get(ob.class)?;
                let look = self.looks.get(ob.class)?;
                let var = self.options.parts.get(i).copied().unwrap_or_default();
                let (sin, cos) = ob.angle_rad.sin_cos();
                let (hl, hw) = (
                    class.length_cm / 2.0 * var.scale,
                    class.width_cm / 2.0 * var.scale,
                );
                let z0 = ob.z_cm;
                let z1 = ob.z_cm + class.height_cm;
                let mut corners = Vec::new();
                for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                    let x = ob.x_cm + cos * hl * sx - sin * hw * sy;
                    let y = ob.y_cm + sin * hl * sx + cos * hw * sy;
                    corners.push([x, y, z0]);
                    corners.push([x, y, z1]);
                }
                Some(Prepared {
                    index: i,
                    c: Vector3::new(ob.x_cm, ob.y_cm, z0),
                    cos,
                    sin,
                    hl,
                    hw,
                    z0,
                    z1,
                    look,
                    var,
                    bbox: self.bbox_of(&corners, 2),
                })
            })
            .collect()
    }

    /// Share of each world object's top face that the camera sees (by
    /// index; 0 for an object outside the picture or of no class): points
    /// of the top are seen when no other part, piece of cover or the arm at
    /// `arm` lies between them and the camera, and they fall in the frame.
    /// Ground truth for the labels of training scenes.
    pub fn visible_fractions(&self, world: &World, arm: Option<&Joints>) -> Vec<f64> {
        const ALONG: usize = 16;
        const ACROSS: usize = 6;
        let prepared = self.prepare(world);
        let capsules = match arm {
            Some(j) if self.options.draw_arm => self.capsules(j),
            _ => Vec::new(),
        };
        let cover_z = self.cover_z(&prepared);
        let (w, h) = (self.truth.width_px as f64, self.truth.height_px as f64);
        let o = self.truth.centre();
        let mut out = vec![0.0; world.objects.len()];
        for ob in &prepared {
            let mut seen = 0usize;
            for i in 0..ALONG {
                for j in 0..ACROSS {
                    let lx = ob.hl * ((i as f64 + 0.5) / ALONG as f64 * 2.0 - 1.0);
                    let ly = ob.hw * ((j as f64 + 0.5) / ACROSS as f64 * 2.0 - 1.0);
                    let p = Vector3::new(
                        ob.c.x + ob.cos * lx - ob.sin * ly,
                        ob.c.y + ob.sin * lx + ob.cos * ly,
                        ob.z1,
                    );
                    let in_frame = self
                        .truth
                        .project([p.x, p.y, p.z])
                        .is_some_and(|[u, v]| u >= 0.0 && v >= 0.0 && u < w && v < h);
                    if !in_frame {
                        continue;
                    }
                    // the ray from the camera reaches p at t = 1
                    let d = p - o;
                    let before = 1.0 - 1e-9;
                    let hidden = prepared.iter().any(|other| {
                        other.index != ob.index && other.hit(o, d).is_some_and(|(t, ..)| t < before)
                    }) || capsules
                        .iter()
                        .any(|cap| ray_capsule(o, d, cap).is_some_and(|(t, _)| t < before))
                        || (d.z < 0.0 && {
                            let t = (cover_z - o.z) / d.z;
                            let q = o + d * t;
                            t < before
                                && self
                                    .options
                                    .cover
                                    .iter()
                                    .any(|c| c.colour_at(q.x, q.y).is_some())
                        });
                    if !hidden {
                        seen += 1;
                    }
                }
            }
            out[ob.index] = seen as f64 / (ALONG * ACROSS) as f64;
        }
        out
    }

    /// Render the world with the arm at `arm` (None: no arm in view) as a BGR frame.
    /// `frame_seed` drives lighting and noise; the same inputs give the same picture.
    pub fn render(
        &self,
        world: &World,
        arm: Option<&Joints>,
        frame_seed: u64,
    ) -> Result<Mat, VisionError> {
        let (w, h) = (self.truth.width_px as usize, self.truth.height_px as usize);
        let light = self.light(frame_seed);
        let o = self.truth.centre();
        let prepared = self.prepare(world);
        let capsules = match arm {
            Some(j) if self.options.draw_arm => self.capsules(j),
            _ => Vec::new(),
        };
        let cover = &self.options.cover;
        let cover_z = self.cover_z(&prepared);
        let cover_at = |p: &Vector3<f64>| cover.iter().rev().find_map(|c| c.colour_at(p.x, p.y));
        // shadow offset per cm of height (table frame)
        let lz = light.dir.z.max(0.2);
        let shadow_dx = -light.dir.x / lz;
        let shadow_dy = -light.dir.y / lz;
        let view_gain = light.gain as f32;
        // per part: its shadow's shift from its footprint, and how far it
        // reaches past it (the same for every pixel)
        let shadow_of: Vec<(f64, f64, f64)> = prepared
            .iter()
            .map(|ob| {
                let (dx, dy) = (shadow_dx * ob.z1 * 0.5, shadow_dy * ob.z1 * 0.5);
                (dx, dy, dx.hypot(dy))
            })
            .collect();

        let table = if self.options.black_background {
            Arc::new(Vec::new())
        } else {
            self.table_colours()
        };
        let mut out = vec![0u8; w * h * 3];
        let (cxp, cyp) = (self.truth.cx, self.truth.cy);
        let diag2 = (w * w + h * h) as f64 / 4.0;
        let band = |v0: usize, rows: &mut [u8]| {
            for (vi, row) in rows.chunks_mut(w * 3).enumerate() {
                let v = v0 + vi;
                for u in 0..w {
                    let d = self.rays[v * w + u];
                    let d = Vector3::new(d[0], d[1], d[2]);
                    let mut best_t = f64::INFINITY;
                    let mut colour = [0.0f32; 3];
                    // objects
                    for ob in &prepared {
                        let [u0, v0, u1, v1] = ob.bbox;
                        let (ui, vi) = (u as i32, v as i32);
                        if ui < u0 || ui > u1 || vi < v0 || vi > v1 {
                            continue;
                        }
                        let Some((t0, axis, hit, sgn)) = ob.hit(o, d) else {
                            continue;
                        };
                        if t0 >= best_t {
                            continue;
                        }
                        best_t = t0;
                        let look = ob.look;
                        if axis == 2 {
                            // top face: texture, x along the long axis, texture row 0 at +y side
                            let s = (hit[0] + ob.hl) / (2.0 * ob.hl) * (look.tex_w as f64 - 1.0);
                            let tt = (ob.hw - hit[1]) / (2.0 * ob.hw) * (look.tex_h as f64 - 1.0);
                            let mut c = sample(&look.tex, look.tex_w, look.tex_h, s, tt);
                            let var = &ob.var;
                            for (ch, k) in c.iter_mut().zip(var.tint) {
                                *ch *= k;
                            }
                            if var.wear > 0.0 {
                                // scuffs: patches where the print is rubbed
                                // towards a dull grey
                                let n = value_noise(hit[0] * 2.5, hit[1] * 2.5, var.seed) * 0.7
                                    + value_noise(hit[0] * 12.0, hit[1] * 12.0, var.seed ^ 1) * 0.3;
                                let k = smoothstep(
                                    1.0 - var.wear as f64 - 0.05,
                                    1.0 - var.wear as f64 + 0.05,
                                    n as f64,
                                ) as f32
                                    * 0.6;
                                for ch in &mut c {
                                    *ch += (0.55 - *ch) * k;
                                }
                            }
                            let diff = (light.ambient + (1.0 - light.ambient) * light.dir.z) as f32;
                            for ch in &mut c {
                                *ch *= diff;
                            }
                            if look.metal {
                                // Blinn-Phong on the top (normal +z)
                                let view = -d.normalize();
                                let half = (view + light.dir).normalize();
                                let spec = half.z.max(0.0).powf(40.0) as f32 * 0.45;
                                for ch in &mut c {
                                    *ch += spec;
                                }
                            }
                            colour = c;
                        } else {
                            // side face: normal along local axis
                            let (nx, ny) = if axis == 0 { (sgn, 0.0) } else { (0.0, sgn) };
                            let wn = Vector3::new(
                                ob.cos * nx - ob.sin * ny,
                                ob.sin * nx + ob.cos * ny,
                                0.0,
                            );
                            let lam = wn.dot(&light.dir).max(0.0);
                            let k = (light.ambient * 0.8 + (1.0 - light.ambient) * lam) as f32;
                            colour = [look.side[0] * k, look.side[1] * k, look.side[2] * k];
                        }
                    }
                    // arm
                    for cap in &capsules {
                        let [u0, v0, u1, v1] = cap.bbox;
                        let (ui, vi) = (u as i32, v as i32);
                        if ui < u0 || ui > u1 || vi < v0 || vi > v1 {
                            continue;
                        }
                        if let Some((t, n)) = ray_capsule(o, d, cap)
                            && t < best_t
                        {
                            best_t = t;
                            let lam = n.dot(&light.dir).max(0.0);
                            let view = -d.normalize();
                            let half = (view + light.dir).normalize();
                            let spec = n.dot(&half).max(0.0).powf(30.0) * 0.25;
                            let diffuse = light.ambient + (1.0 - light.ambient) * lam;
                            colour = match cap.paint {
                                Some(p) => p.map(|c| c * diffuse as f32 + spec as f32),
                                None => {
                                    let k = (0.09 * diffuse + spec) as f32;
                                    [k, k, k * 1.05]
                                }
                            };
                        }
                    }
                    // table, where nothing nearer was hit (objects and arm are above it)
                    if best_t.is_infinite() && !self.options.black_background && d.z < 0.0 {
                        let t = -o.z / d.z;
                        let p = o + d * t;
                        let mut c = table[v * w + u];
                        let mut shade =
                            (light.ambient + (1.0 - light.ambient) * light.dir.z) as f32;
                        if self.options.shadows {
                            let mut lit = 1.0f64;
                            for (ob, &(ax, ay, ex)) in prepared.iter().zip(&shadow_of) {
                                let sx = p.x - ax - ob.c.x;
                                let sy = p.y - ay - ob.c.y;
                                let lx = ob.cos * sx + ob.sin * sy;
                                let ly = -ob.sin * sx + ob.cos * sy;
                                let qx = lx.abs() - ob.hl - ex * 0.5;
                                let qy = ly.abs() - ob.hw - ex * 0.5;
                                let sd = qx.max(qy);
                                if sd < 0.6 {
                                    lit = lit.min(0.55 + 0.45 * smoothstep(-0.4, 0.6, sd));
                                }
                            }
                            if self.options.arm_shadow
                                && capsules
                                    .iter()
                                    .any(|cap| ray_capsule(p, light.dir, cap).is_some())
                            {
                                lit = lit.min(0.55);
                            }
                            shade *= lit as f32;
                        }
                        for ch in &mut c {
                            *ch *= shade;
                        }
                        colour = c;
                    }
                    // clutter over the parts, nearer than anything else hit
                    if !cover.is_empty()
                        && d.z < 0.0
                        && let t = (cover_z - o.z) / d.z
                        && t < best_t
                        && let Some(mut c) = cover_at(&(o + d * t))
                    {
                        let shade = (light.ambient + (1.0 - light.ambient) * light.dir.z) as f32;
                        for ch in &mut c {
                            *ch *= shade;
                        }
                        colour = c;
                    }
                    // vignetting, gain
                    let du = u as f64 - cxp;
                    let dv = v as f64 - cyp;
                    let vig = (1.0 - 0.25 * (du * du + dv * dv) / diag2) as f32;
                    let idx = u * 3;
                    for (k, ch) in colour.iter().rev().enumerate() {
                        row[idx + k] =
                            (ch * vig * view_gain * 255.0).round().clamp(0.0, 255.0) as u8;
                    }
                }
            }
        };
        run_bands(&mut out, w * 3, h, &band);
        self.finish(out, frame_seed)
    }

    /// Noise, blur, and wrap the buffer into a Mat.
    fn finish(&self, mut out: Vec<u8>, frame_seed: u64) -> Result<Mat, VisionError> {
        let (w, h) = (self.truth.width_px as i32, self.truth.height_px as i32);
        if self.options.noise_sigma > 0.0 {
            let s = self.options.noise_sigma as f32;
            let mut normal = vary::normal_stream(frame_seed ^ 0x5e15_0e5e_1500_e5e1);
            for px in out.iter_mut() {
                let n = normal();
                *px = (*px as f32 + n * s).round().clamp(0.0, 255.0) as u8;
            }
        }
        let mut m = Mat::new_rows_cols_with_default(h, w, opencv::core::CV_8UC3, Scalar::all(0.0))
            .map_err(VisionError::cv("frame"))?;
        m.data_bytes_mut()
            .map_err(VisionError::cv("frame"))?
            .copy_from_slice(&out);
        if self.options.blur_sigma_px > 0.0 {
            let mut b = Mat::default();
            imgproc::gaussian_blur(
                &m,
                &mut b,
                opencv::core::Size::new(0, 0),
                self.options.blur_sigma_px,
                self.options.blur_sigma_px,
                opencv::core::BORDER_REFLECT,
            )
            .map_err(VisionError::cv("blur"))?;
            m = b;
        }
        Ok(m)
    }

    /// Render a chessboard at `board` over a plain grey background
    /// (calibration pictures). Edges are anti-aliased analytically.
    pub fn render_board(&self, board: &BoardPose, frame_seed: u64) -> Result<Mat, VisionError> {
        let (w, h) = (self.truth.width_px as usize, self.truth.height_px as usize);
        let o = self.truth.centre();
        let bx = Vector3::from(board.x_axis);
        let by = Vector3::from(board.y_axis);
        let n = bx.cross(&by);
        let p0 = Vector3::from(board.origin_cm);
        let s = board.square_cm;
        // board squares: corners at integer (i, j) in square units; the board
        // spans -1 .. cols and -1 .. rows, with a white margin of half a square
        let (ncols, nrows) = (board.cols as f64, board.rows as f64);
        let plane = |d: Vector3<f64>| -> Option<(f64, f64)> {
            let den = n.dot(&d);
            if den.abs() < 1e-9 {
                return None;
            }
            let t = n.dot(&(p0 - o)) / den;
            if t <= 0.0 {
                return None;
            }
            let q = o + d * t - p0;
            Some((q.dot(&bx) / s, q.dot(&by) / s))
        };
        let light = self.light(frame_seed);
        let mut out = vec![0u8; w * h * 3];
        let band = |v0: usize, rows: &mut [u8]| {
            for (vi, row) in rows.chunks_mut(w * 3).enumerate() {
                let v = v0 + vi;
                for u in 0..w {
                    let d = self.rays[v * w + u];
                    let mut g = 0.45f64; // background
                    if let Some((a, b)) = plane(Vector3::new(d[0], d[1], d[2])) {
                        // pixel footprint in square units from the neighbours
                        let du = if u + 1 < w {
                            self.rays[v * w + u + 1]
                        } else {
                            self.rays[v * w + u - 1]
                        };
                        let dv = if v + 1 < h {
                            self.rays[(v + 1) * w + u]
                        } else {
                            self.rays[(v - 1) * w + u]
                        };
                        let fa = plane(Vector3::new(du[0], du[1], du[2]));
                        let fb = plane(Vector3::new(dv[0], dv[1], dv[2]));
                        let (wa, wb) = match (fa, fb) {
                            (Some((a1, b1)), Some((a2, b2))) => (
                                (a1 - a).abs() + (a2 - a).abs(),
                                (b1 - b).abs() + (b2 - b).abs(),
                            ),
                            _ => (0.05, 0.05),
                        };
                        let inside_board =
                            a > -1.5 && a < ncols + 0.5 && b > -1.5 && b < nrows + 0.5;
                        if inside_board {
                            // squares inside -1 .. cols, -1 .. rows; margin white
                            let in_squares = a > -1.0 && a < ncols && b > -1.0 && b < nrows;
                            if in_squares {
                                let tri = |x: f64, wx: f64| {
                                    // signed distance to the nearest integer line, sign by square parity
                                    let f = x - x.floor();
                                    let dist = f.min(1.0 - f);
                                    let sign = if (x.floor() as i64).rem_euclid(2) == 0 {
                                        1.0
                                    } else {
                                        -1.0
                                    };
                                    sign * (dist / (0.5 * wx.max(1e-6))).min(1.0)
                                };
                                let val = tri(a, wa) * tri(b, wb);
                                // corner (0,0) square (-1..0, -1..0) is black
                                g = 0.5 + 0.42 * val;
                            } else {
                                g = 0.92;
                            }
                        }
                    }
                    let k = g * (0.8 + 0.2 * light.gain);
                    let idx = u * 3;
                    let b8 = (k * 255.0).round().clamp(0.0, 255.0) as u8;
                    row[idx] = b8;
                    row[idx + 1] = b8;
                    row[idx + 2] = b8;
                }
            }
        };
        run_bands(&mut out, w * 3, h, &band);
        self.finish(out, frame_seed)
    }

    /// Random board poses whose corners are all well inside the picture,
    /// for `count` calibration views (deterministic from `seed`).
    pub fn calibration_poses(
        &self,
        cols: u32,
        rows: u32,
        square_cm: f64,
        count: usize,
        seed: u64,
    ) -> Vec<BoardPose> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let o = self.truth.centre();
        let axis = self.truth.r_wc() * Vector3::new(0.0, 0.0, 1.0);
        let mut out = Vec::new();
        let mut tries = 0;
        while out.len() < count && tries < count * 200 {
            tries += 1;
            let depth = rng.gen_range(22.0..34.0);
            let centre = o
                + axis * depth
                + Vector3::new(rng.gen_range(-4.0..4.0), rng.gen_range(-3.0..3.0), 0.0);
            let tilt_axis = Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), 0.0);
            if tilt_axis.norm() < 0.1 {
                continue;
            }
            let rot = Rotation3::from_axis_angle(
                &nalgebra::Unit::new_normalize(tilt_axis),
                rng.gen_range(5.0..40.0_f64).to_radians(),
            ) * Rotation3::from_axis_angle(&Vector3::z_axis(), rng.gen_range(-0.5..0.5));
            let bx = rot * Vector3::new(1.0, 0.0, 0.0);
            let by = rot * Vector3::new(0.0, -1.0, 0.0);
            let half = Vector3::new(0.0, 0.0, 0.0)
                + bx * (square_cm * (cols as f64 - 1.0) / 2.0)
                + by * (square_cm * (rows as f64 - 1.0) / 2.0);
            let p0 = centre - half;
            let pose = BoardPose {
                cols,
                rows,
                square_cm,
                origin_cm: [p0.x, p0.y, p0.z],
                x_axis: [bx.x, bx.y, bx.z],
                y_axis: [by.x, by.y, by.z],
            };
            let margin = 25.0;
            let ok = [
                (-1.0, -1.0),
                (cols as f64, -1.0),
                (-1.0, rows as f64),
                (cols as f64, rows as f64),
            ]
            .iter()
            .all(|&(i, j)| {
                let p = p0 + bx * (square_cm * i) + by * (square_cm * j);
                match self.truth.project([p.x, p.y, p.z]) {
                    Some([u, v]) => {
                        u > margin
                            && v > margin
                            && u < self.truth.width_px as f64 - margin
                            && v < self.truth.height_px as f64 - margin
                    }
                    None => false,
                }
            });
            if ok {
                out.push(pose);
            }
        }
        out
    }
}

/// Run `band(first_row, rows)` over horizontal bands of a picture's buffer
/// (`row_len` items a row) on a few threads (rows are independent).
fn run_bands<T: Send, F: Fn(usize, &mut [T]) + Sync>(
    out: &mut [T],
    row_len: usize,
    h: usize,
    band: &F,
) {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .clamp(1, 8);
    let rows_per = h.div_ceil(threads).max(1);
    std::thread::scope(|s| {
        for (i, chunk) in out.chunks_mut(rows_per * row_len).enumerate() {
            s.spawn(move || band(i * rows_per, chunk));
        }
    });
}

fn ray_capsule(o: Vector3<f64>, d: Vector3<f64>, cap: &Capsule) -> Option<(f64, Vector3<f64>)> {
    // Ray against the cylinder part, then the two end spheres; nearest hit wins.
    let ba = cap.b - cap.a;
    let oa = o - cap.a;
    let baba = ba.dot(&ba);
    let bard = ba.dot(&d);
    let baoa = ba.dot(&oa);
    let rdoa = d.dot(&oa);
    let oaoa = oa.dot(&oa);
    let dd = d.dot(&d);
    let a = baba * dd - bard * bard;
    let b = baba * rdoa - baoa * bard;
    let c = baba * oaoa - baoa * baoa - cap.r * cap.r * baba;
    let mut best: Option<(f64, Vector3<f64>)> = None;
    if a.abs() > 1e-12 {
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let y = baoa + t * bard;
            if t > 0.0 && y > 0.0 && y < baba {
                let p = o + d * t;
                let axis_p = cap.a + ba * (y / baba);
                best = Some((t, (p - axis_p).normalize()));
            }
        }
    }
    for e in [cap.a, cap.b] {
        let oc = o - e;
        let b = oc.dot(&d);
        let c = oc.dot(&oc) - cap.r * cap.r;
        let disc = b * b - dd * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / dd;
            if t > 0.0 && best.is_none_or(|(bt, _)| t < bt) {
                let p = o + d * t;
                best = Some((t, (p - e).normalize()));
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::WorldObject;

    #[test]
    fn distortion_round_trip() {
        let cfg = CellConfig::default_cell().unwrap();
        let cam = TrueCamera::for_cell(&cfg, 3);
        for (u, v) in [(10.0, 10.0), (320.0, 240.0), (630.0, 470.0), (100.0, 400.0)] {
            let (x, y) = cam.undistort_px(u, v);
            let (xd, yd) = cam.distort(x, y);
            assert!(((xd * cam.fx + cam.cx) - u).abs() < 1e-6);
            assert!(((yd * cam.fy + cam.cy) - v).abs() < 1e-6);
        }
    }

    /// The table's colours are kept from one frame to the next; a surface,
    /// transform or clutter changed in the options in between must show.
    #[test]
    fn a_changed_table_shows_in_the_next_frame() {
        let cfg = CellConfig::default_cell().unwrap();
        let world = World {
            objects: vec![part(0, 14.0, 12.0, 0.0, 0.3)],
        };
        let fresh = |o: &RenderOptions| {
            let c = SimCamera::new(&cfg, TrueCamera::for_cell(&cfg, 1), o.clone()).unwrap();
            c.render(&world, None, 7).unwrap()
        };
        let same = |a: &Mat, b: &Mat| {
            use opencv::prelude::MatTraitConstManual;
            a.data_bytes().unwrap() == b.data_bytes().unwrap()
        };
        let mut cam = SimCamera::for_cell(&cfg, 1).unwrap();
        let first = cam.render(&world, None, 7).unwrap();
        assert!(same(&first, &cam.render(&world, None, 7).unwrap()));
        let changes: [fn(&mut RenderOptions, &CellConfig); 4] = [
            |o, _| o.surface = Surface::Carpet,
            |o, _| {
                o.surface_transform = Some(SurfaceTransform {
                    scale: 1.5,
                    angle_rad: 0.4,
                    offset_cm: [3.0, -2.0],
                    recolour: None,
                })
            },
            |o, _| {
                o.surface_transform = Some(SurfaceTransform {
                    recolour: Some(vary::Recolour {
                        order: [1, 2, 0],
                        ..vary::Recolour::none()
                    }),
                    ..SurfaceTransform::identity()
                })
            },
            |o, cfg| o.clutter = clutter::scatter_clutter(cfg, 4, 3),
        ];
        for change in changes {
            let before = cam.render(&world, None, 7).unwrap();
            change(&mut cam.options, &cfg);
            let after = cam.render(&world, None, 7).unwrap();
            assert!(!same(&before, &after), "{:?}", cam.options);
            assert!(same(&after, &fresh(&cam.options)), "{:?}", cam.options);
        }
    }

    fn part(class: usize, x: f64, y: f64, z: f64, angle: f64) -> WorldObject {
        WorldObject {
            class,
            x_cm: x,
            y_cm: y,
            z_cm: z,
            angle_rad: angle,
            held: false,
        }
    }

    #[test]
    fn visible_shares_see_parts_over_parts_clutter_and_the_frame_edge() {
        let cfg = CellConfig::default_cell().unwrap();
        let mut cam = SimCamera::for_cell(&cfg, 1).unwrap();
        cam.options.draw_arm = false;
        let h0 = cfg.classes[0].height_cm;
        let ws = &cfg.workspace;
        let (cx, cy) = (
            (ws.x_cm.min + ws.x_cm.max) / 2.0,
            (ws.y_cm.min + ws.y_cm.max) / 2.0,
        );
        // alone, in the middle: all of it
        let mut world = World {
            objects: vec![part(0, cx, cy, 0.0, 0.0)],
        };
        assert_eq!(cam.visible_fractions(&world, None), vec![1.0]);
        // another laid across its middle, on top of it: some of it hidden,
        // the one on top wholly seen
        world.objects.push(part(1, cx, cy, h0, PI / 2.0));
        let v = cam.visible_fractions(&world, None);
        assert!(v[0] > 0.3 && v[0] < 0.95, "under {}", v[0]);
        assert_eq!(v[1], 1.0);
        // a paper scrap over the first one's half
        world.objects.pop();
        let len = cfg.classes[0].length_cm;
        cam.options.cover = vec![Clutter {
            kind: ClutterKind::Paper,
            x_cm: cx + len / 2.0,
            y_cm: cy,
            angle_rad: 0.0,
            half_cm: [len / 2.0, 3.0],
            colour: [0.9, 0.9, 0.9],
        }];
        let v = cam.visible_fractions(&world, None)[0];
        assert!((v - 0.5).abs() < 0.1, "half under paper: {v}");
        cam.options.cover.clear();
        // far outside the frame: none of it
        world.objects[0].x_cm = ws.x_cm.max + 200.0;
        assert_eq!(cam.visible_fractions(&world, None), vec![0.0]);
    }

    #[test]
    fn workspace_is_in_view_and_upright() {
        let cfg = CellConfig::default_cell().unwrap();
        let cam = TrueCamera::for_cell(&cfg, 1);
        let ws = &cfg.workspace;
        for (x, y) in [
            (ws.x_cm.min, ws.y_cm.min),
            (ws.x_cm.max, ws.y_cm.max),
            (ws.x_cm.min, ws.y_cm.max),
        ] {
            let [u, v] = cam.table_to_px(x, y).unwrap();
            assert!(
                u > 0.0 && u < 640.0 && v > 0.0 && v < 480.0,
                "({x},{y}) -> ({u},{v})"
            );
        }
        let a = cam.table_to_px(5.0, 5.0).unwrap();
        let b = cam.table_to_px(25.0, 15.0).unwrap();
        assert!(b[0] > a[0] && b[1] < a[1], "u follows +x, v follows -y");
    }
}
