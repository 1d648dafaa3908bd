//! How the simulated table and parts look: the six procedural table
//! surfaces (or a picture), each class's deterministic top texture and
//! material, and the texture sampling the renderer uses.

use std::path::{Path, PathBuf};

use opencv::core::{Mat, MatTraitConst, MatTraitConstManual, Scalar};
use opencv::imgproc;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::vision::VisionError;

/// The table surfaces: procedural versions of the U-Net paper's six, or
/// pictures from a folder stretched over the workspace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Surface {
    PlasticPlate,
    AntiSlipGrey,
    AntiSlipGreen,
    WoodenSlats,
    OldDesk,
    Carpet,
    /// a picture (from `--surfaces DIR`), stretched over the workspace
    Picture(PathBuf),
}

impl Surface {
    /// The six procedural surfaces, in a fixed order.
    pub const PROCEDURAL: [Surface; 6] = [
        Surface::PlasticPlate,
        Surface::AntiSlipGrey,
        Surface::AntiSlipGreen,
        Surface::WoodenSlats,
        Surface::OldDesk,
        Surface::Carpet,
    ];

    /// Parse a name (`plastic-plate`, ..., `carpet`).
    pub fn from_name(name: &str) -> Option<Surface> {
        Some(match name {
            "plastic-plate" => Surface::PlasticPlate,
            "anti-slip-grey" => Surface::AntiSlipGrey,
            "anti-slip-green" => Surface::AntiSlipGreen,
            "wooden-slats" => Surface::WoodenSlats,
            "old-desk" => Surface::OldDesk,
            "carpet" => Surface::Carpet,
            _ => return None,
        })
    }

    /// A surface as an operator names it (`--surface`): a procedural
    /// surface's name, a picture file, or a folder of pictures (the one
    /// `seed` picks). The error names what was given.
    pub fn parse(spec: &str, seed: u64) -> Result<Surface, VisionError> {
        if let Some(s) = Surface::from_name(spec) {
            return Ok(s);
        }
        let mut p = PathBuf::from(spec);
        if p.is_dir() {
            let files = crate::vision::source::expand_images(spec)?;
            p = files[(seed as usize) % files.len()].clone();
        }
        if !p.is_file() {
            return Err(VisionError::Setting {
                key: "surface".into(),
                reason: format!(
                    "`{spec}`: not a surface name (plastic-plate, anti-slip-grey, anti-slip-green, wooden-slats, old-desk, carpet), a picture file nor a folder of pictures"
                ),
            });
        }
        Ok(Surface::Picture(p))
    }

    /// Name used on the command line and in reports.
    pub fn name(&self) -> String {
        match self {
            Surface::PlasticPlate => "plastic-plate".into(),
            Surface::AntiSlipGrey => "anti-slip-grey".into(),
            Surface::AntiSlipGreen => "anti-slip-green".into(),
            Surface::WoodenSlats => "wooden-slats".into(),
            Surface::OldDesk => "old-desk".into(),
            Surface::Carpet => "carpet".into(),
            Surface::Picture(p) => p.display().to_string(),
        }
    }
}

/// How a class looks: its top texture and material.
#[derive(Debug, Clone)]
pub(super) struct Look {
    /// texture of the top face, RGB 0..1, `tex_w` along the long axis
    pub(super) tex: Vec<[f32; 3]>,
    pub(super) tex_w: usize,
    pub(super) tex_h: usize,
    pub(super) side: [f32; 3],
    pub(super) metal: bool,
}

/// Texture resolution of object tops (texels per cm).
pub(super) const TEX_PER_CM: f64 = 40.0;

/// Deterministic hash of integers to `[0, 1)`.
pub(super) fn hash01(x: i64, y: i64, seed: u64) -> f32 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Smooth value noise at `(x, y)` (cell size 1).
pub(super) fn value_noise(x: f64, y: f64, seed: u64) -> f32 {
    let xi = x.floor();
    let yi = y.floor();
    let fx = (x - xi) as f32;
    let fy = (y - yi) as f32;
    let sx = fx * fx * (3.0 - 2.0 * fx);
    let sy = fy * fy * (3.0 - 2.0 * fy);
    let (xi, yi) = (xi as i64, yi as i64);
    let a = hash01(xi, yi, seed);
    let b = hash01(xi + 1, yi, seed);
    let c = hash01(xi, yi + 1, seed);
    let d = hash01(xi + 1, yi + 1, seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

pub(super) fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

pub(super) fn rgb(r: u8, g: u8, b: u8) -> [f32; 3] {
    [r as f32 / 255.0, g as f32 / 255.0, b as f32 / 255.0]
}

pub(super) fn name_seed(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

pub(super) type Bgr = (f64, f64, f64);

/// Build the top texture of a class with OpenCV drawing (text, shapes),
/// deterministic from the class name.
pub(super) fn make_look(name: &str, length_cm: f64, width_cm: f64) -> Result<Look, VisionError> {
    let tw = (length_cm * TEX_PER_CM).round().max(8.0) as i32;
    let th = (width_cm * TEX_PER_CM).round().max(8.0) as i32;
    let seed = name_seed(name);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // (base BGR, ink BGR, side RGB, metal)
    let (base, inks, side, metal): (Bgr, Vec<Bgr>, [f32; 3], bool) = match name {
        "aluminium" => (
            (228.0, 232.0, 235.0),
            vec![
                (60.0, 60.0, 70.0),
                (120.0, 120.0, 130.0),
                (30.0, 40.0, 160.0),
            ],
            rgb(200, 200, 196),
            false,
        ),
        "plastic" => (
            (28.0, 28.0, 30.0),
            vec![
                (150.0, 150.0, 150.0),
                (90.0, 90.0, 95.0),
                (200.0, 200.0, 200.0),
            ],
            rgb(22, 22, 24),
            false,
        ),
        "metal-a" | "metal-b" => (
            (150.0, 155.0, 160.0),
            vec![
                (35.0, 37.0, 40.0),
                (240.0, 240.0, 242.0),
                (70.0, 72.0, 75.0),
            ],
            rgb(120, 122, 125),
            true,
        ),
        "battery" => (
            (20.0, 110.0, 230.0),
            vec![
                (10.0, 10.0, 10.0),
                (240.0, 240.0, 240.0),
                (40.0, 200.0, 240.0),
            ],
            rgb(200, 90, 20),
            false,
        ),
        "matchbox" => (
            (40.0, 190.0, 230.0),
            vec![
                (30.0, 30.0, 180.0),
                (20.0, 20.0, 20.0),
                (230.0, 230.0, 230.0),
            ],
            rgb(170, 40, 30),
            false,
        ),
        "card-reader" => (
            (150.0, 70.0, 20.0),
            vec![
                (250.0, 250.0, 250.0),
                (40.0, 220.0, 250.0),
                (20.0, 20.0, 20.0),
            ],
            rgb(30, 60, 140),
            false,
        ),
        _ => {
            let b = (
                rng.gen_range(40.0..220.0),
                rng.gen_range(40.0..220.0),
                rng.gen_range(40.0..220.0),
            );
            let inv = (255.0 - b.0, 255.0 - b.1, 255.0 - b.2);
            (
                b,
                vec![inv, (20.0, 20.0, 20.0), (235.0, 235.0, 235.0)],
                [b.2 as f32 / 300.0, b.1 as f32 / 300.0, b.0 as f32 / 300.0],
                false,
            )
        }
    };
    let cv = VisionError::cv;
    let mut m = Mat::new_rows_cols_with_default(
        th,
        tw,
        opencv::core::CV_8UC3,
        Scalar::new(base.0, base.1, base.2, 0.0),
    )
    .map_err(cv("texture"))?;
    let ink = |rng: &mut ChaCha8Rng| {
        let c = inks[rng.gen_range(0..inks.len())];
        Scalar::new(c.0, c.1, c.2, 0.0)
    };
    // border
    imgproc::rectangle(
        &mut m,
        opencv::core::Rect::new(3, 3, tw - 6, th - 6),
        ink(&mut rng),
        2,
        imgproc::LINE_AA,
        0,
    )
    .map_err(cv("texture"))?;
    // shapes
    for _ in 0..(tw * th / 1200).clamp(8, 24) {
        let kind = rng.gen_range(0..4);
        let c = ink(&mut rng);
        let x = rng.gen_range(4..tw - 4);
        let y = rng.gen_range(4..th - 4);
        let r = rng.gen_range((th / 8).max(3)..(th / 3).max(6));
        let thick = if rng.gen_bool(0.5) {
            -1
        } else {
            rng.gen_range(2..5)
        };
        match kind {
            0 => imgproc::circle(
                &mut m,
                opencv::core::Point::new(x, y),
                r,
                c,
                thick,
                imgproc::LINE_AA,
                0,
            ),
            1 => imgproc::rectangle(
                &mut m,
                opencv::core::Rect::new(x, y, r * 2, r),
                c,
                thick,
                imgproc::LINE_AA,
                0,
            ),
            2 => imgproc::line(
                &mut m,
                opencv::core::Point::new(x, y),
                opencv::core::Point::new(
                    (x + rng.gen_range(-30..30)).clamp(0, tw - 1),
                    (y + rng.gen_range(-20..20)).clamp(0, th - 1),
                ),
                c,
                rng.gen_range(3..7),
                imgproc::LINE_AA,
                0,
            ),
            _ => imgproc::ellipse(
                &mut m,
                opencv::core::Point::new(x, y),
                opencv::core::Size::new(r, r / 2 + 1),
                rng.gen_range(0.0..180.0),
                0.0,
                rng.gen_range(90.0..360.0),
                c,
                thick.max(1),
                imgproc::LINE_AA,
                0,
            ),
        }
        .map_err(cv("texture"))?;
    }
    // text: the class name and a code, as printed or stamped on the part
    let texts = [
        name.to_uppercase(),
        format!("{:04X}-{}", seed & 0xffff, rng.gen_range(10..99)),
    ];
    for (k, t) in texts.iter().enumerate() {
        let scale = (th as f64 / 55.0).clamp(0.8, 2.2);
        imgproc::put_text(
            &mut m,
            t,
            opencv::core::Point::new(8, (th as f64 * (0.4 + 0.35 * k as f64)) as i32),
            if k == 0 {
                imgproc::FONT_HERSHEY_DUPLEX
            } else {
                imgproc::FONT_HERSHEY_SIMPLEX
            },
            scale,
            ink(&mut rng),
            if k == 0 { 3 } else { 2 },
            imgproc::LINE_AA,
            false,
        )
        .map_err(cv("texture"))?;
    }
    let bytes = m.data_bytes().map_err(cv("texture"))?;
    let mut tex = Vec::with_capacity((tw * th) as usize);
    for (i, px) in bytes.chunks_exact(3).enumerate() {
        let x = (i % tw as usize) as f64;
        let y = (i / tw as usize) as f64;
        let mut c = [
            px[2] as f32 / 255.0,
            px[1] as f32 / 255.0,
            px[0] as f32 / 255.0,
        ];
        if metal {
            // brushed along the long axis
            let b = value_noise(x * 0.05, y * 1.3, seed) * 0.12 - 0.06;
            for ch in &mut c {
                *ch = (*ch + b).clamp(0.0, 1.0);
            }
        } else {
            let b = value_noise(x * 0.3, y * 0.3, seed) * 0.04 - 0.02;
            for ch in &mut c {
                *ch = (*ch + b).clamp(0.0, 1.0);
            }
        }
        tex.push(c);
    }
    Ok(Look {
        tex,
        tex_w: tw as usize,
        tex_h: th as usize,
        side,
        metal,
    })
}

/// Bilinear sample of an RGB float texture at texel coordinates.
pub(super) fn sample(tex: &[[f32; 3]], w: usize, h: usize, x: f64, y: f64) -> [f32; 3] {
    let x = x.clamp(0.0, (w - 1) as f64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let x0 = x.floor() as usize;
    let y0 = y.floor() as usize;
    let x1 = (x0 + 1).min(w - 1);
    let y1 = (y0 + 1).min(h - 1);
    let fx = (x - x0 as f64) as f32;
    let fy = (y - y0 as f64) as f32;
    let p = |xx: usize, yy: usize| tex[yy * w + xx];
    let (a, b, c, d) = (p(x0, y0), p(x1, y0), p(x0, y1), p(x1, y1));
    let mut out = [0.0; 3];
    for k in 0..3 {
        let top = a[k] + (b[k] - a[k]) * fx;
        let bot = c[k] + (d[k] - c[k]) * fx;
        out[k] = top + (bot - top) * fy;
    }
    out
}

pub(super) fn load_picture(path: &Path) -> Result<(Vec<[f32; 3]>, usize, usize), VisionError> {
    let m = crate::vision::source::read_bgr(path)?;
    let (w, h) = (m.cols() as usize, m.rows() as usize);
    let m = if m.is_continuous() {
        m
    } else {
        m.try_clone().map_err(VisionError::cv("picture"))?
    };
    let bytes = m.data_bytes().map_err(VisionError::cv("picture"))?;
    let px = bytes
        .chunks_exact(3)
        .map(|p| {
            [
                p[2] as f32 / 255.0,
                p[1] as f32 / 255.0,
                p[0] as f32 / 255.0,
            ]
        })
        .collect();
    Ok((px, w, h))
}
