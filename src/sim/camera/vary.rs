//! Variations of training scenes (issue 18, `dataset generate --vary`):
//! what a real cell's light and camera do to a picture that the renderer's
//! one lamp and clean sensor do not, and how one part differs from another
//! of its class. Each is drawn from a seeded generator, within what a real
//! cell shows; [`CameraVariation::apply`] works on the rendered BGR frame.

use std::f64::consts::PI;

use image::ImageEncoder;
use rand::Rng;

use super::PartVariation;

/// What the light and the camera do to one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraVariation {
    /// per channel (B, G, R) gain: colour temperature and white balance
    pub gain: [f32; 3],
    /// overall exposure
    pub exposure: f32,
    /// a linear light gradient across the frame: brightness changes by
    /// this share from the centre to the frame's edge, along `gradient_rad`
    pub gradient: f32,
    pub gradient_rad: f64,
    /// extra vignetting at the corners (share of brightness lost)
    pub vignette: f32,
    /// soft specular highlights: centre (px), radius (px), strength (0..1)
    pub highlights: Vec<([f64; 2], f64, f32)>,
    /// sensor noise, grey levels
    pub noise_sigma: f32,
    /// Gaussian blur sigma (px); 0: none
    pub blur_sigma_px: f64,
    /// JPEG quality the frame went through (None: none)
    pub jpeg_quality: Option<u8>,
}

impl CameraVariation {
    /// No change at all.
    pub fn none() -> CameraVariation {
        CameraVariation {
            gain: [1.0; 3],
            exposure: 1.0,
            gradient: 0.0,
            gradient_rad: 0.0,
            vignette: 0.0,
            highlights: vec![],
            noise_sigma: 0.0,
            blur_sigma_px: 0.0,
            jpeg_quality: None,
        }
    }

    /// A variation drawn for a `w` x `h` frame.
    pub fn draw<R: Rng>(rng: &mut R, w: usize, h: usize) -> CameraVariation {
        // colour temperature from warm (tungsten) to cold (shade), as a
        // red/blue balance, then a small white-balance error per channel
        let temp: f32 = rng.gen_range(-1.0..1.0);
        let wb = |rng: &mut R| rng.gen_range(0.94..1.06);
        let gain = [
            (1.0 - 0.18 * temp) * wb(rng),
            wb(rng),
            (1.0 + 0.18 * temp) * wb(rng),
        ];
        let highlights = (0..rng.gen_range(0..=2))
            .map(|_| {
                (
                    [rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64)],
                    rng.gen_range(15.0..70.0),
                    rng.gen_range(0.15..0.6),
                )
            })
            .collect();
        CameraVariation {
            gain,
            exposure: rng.gen_range(0.65..1.35),
            gradient: rng.gen_range(0.0..0.35),
            gradient_rad: rng.gen_range(-PI..PI),
            vignette: rng.gen_range(0.0..0.3),
            highlights,
            noise_sigma: rng.gen_range(0.0..6.0),
            blur_sigma_px: if rng.gen_bool(0.5) {
                rng.gen_range(0.3..1.3)
            } else {
                0.0
            },
            jpeg_quality: rng.gen_bool(0.6).then(|| rng.gen_range(35..=95)),
        }
    }

    /// Apply to a BGR frame, `w` x `h`, in place; `seed` drives the noise.
    pub fn apply(&self, bgr: &mut [u8], w: usize, h: usize, seed: u64) {
        if bgr.len() != w * h * 3 || w == 0 || h == 0 {
            return;
        }
        let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
        let half_diag2 = cx * cx + cy * cy;
        let (gs, gc) = self.gradient_rad.sin_cos();
        let reach = cx.hypot(cy);
        let mut normal = normal_stream(seed ^ 0x7a11_0c0d_e5ee_d5ed);
        for v in 0..h {
            for u in 0..w {
                let (du, dv) = (u as f64 - cx, v as f64 - cy);
                let along = (du * gc + dv * gs) / reach;
                let mut k = self.exposure
                    * (1.0 + self.gradient * along as f32)
                    * (1.0 - self.vignette * ((du * du + dv * dv) / half_diag2) as f32);
                let mut add = 0.0f32;
                for &([hu, hv], r, s) in &self.highlights {
                    let d2 = ((u as f64 - hu).powi(2) + (v as f64 - hv).powi(2)) / (r * r);
                    if d2 < 9.0 {
                        add += s * 255.0 * (-d2).exp() as f32;
                    }
                }
                k = k.max(0.0);
                let i = (v * w + u) * 3;
                for c in 0..3 {
                    let n = if self.noise_sigma > 0.0 {
                        normal() * self.noise_sigma
                    } else {
                        0.0
                    };
                    let x = bgr[i + c] as f32 * k * self.gain[c] + add + n;
                    bgr[i + c] = x.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        if self.blur_sigma_px > 0.0 {
            blur(bgr, w, h, self.blur_sigma_px);
        }
        if let Some(q) = self.jpeg_quality {
            jpeg_round_trip(bgr, w, h, q);
        }
    }
}

/// A stream of standard normal numbers, deterministic from `seed`:
/// splitmix64, the sum of four 16-bit uniforms (close to Gaussian).
pub(super) fn normal_stream(seed: u64) -> impl FnMut() -> f32 {
    let mut state = seed;
    move || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        let sum = (z & 0xffff) + ((z >> 16) & 0xffff) + ((z >> 32) & 0xffff) + (z >> 48);
        // mean 2 * 65535, variance 4 / 12 * 65535^2
        (sum as f32 / 65535.0 - 2.0) * 1.732_050_8
    }
}

/// Separable Gaussian blur of a BGR buffer, edges clamped.
fn blur(bgr: &mut [u8], w: usize, h: usize, sigma: f64) {
    let r = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-r..=r)
        .map(|x| (-(x * x) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let sum: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / sum).collect();
    let src: Vec<f32> = bgr.iter().map(|&b| b as f32).collect();
    // along rows (a step of 3 values), then along columns (3 w)
    let tmp = blur_pass(&src, w, h, &kernel, r, true);
    let out = blur_pass(&tmp, w, h, &kernel, r, false);
    for (d, s) in bgr.iter_mut().zip(out) {
        *d = s.round().clamp(0.0, 255.0) as u8;
    }
}

/// One pass of a separable blur, along rows or along columns.
fn blur_pass(src: &[f32], w: usize, h: usize, kernel: &[f32], r: i64, rows: bool) -> Vec<f32> {
    let mut out = vec![0.0f32; src.len()];
    let (n, step) = if rows { (w, 3) } else { (h, 3 * w) };
    for v in 0..h {
        for u in 0..w {
            let at = if rows { u } else { v };
            let base = (v * w + u) * 3 - at * step;
            for c in 0..3 {
                let mut acc = 0.0;
                for (ki, k) in kernel.iter().enumerate() {
                    let x = (at as i64 + ki as i64 - r).clamp(0, n as i64 - 1) as usize;
                    acc += k * src[base + x * step + c];
                }
                out[(v * w + u) * 3 + c] = acc;
            }
        }
    }
    out
}

/// Through a JPEG encoder and decoder at `quality`; on any codec error the
/// frame is left as it was.
fn jpeg_round_trip(bgr: &mut [u8], w: usize, h: usize, quality: u8) {
    let rgb: Vec<u8> = bgr.chunks(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
    let mut buf = Vec::new();
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, quality);
    if enc
        .write_image(&rgb, w as u32, h as u32, image::ExtendedColorType::Rgb8)
        .is_err()
    {
        return;
    }
    let Ok(img) = image::load_from_memory_with_format(&buf, image::ImageFormat::Jpeg) else {
        return;
    };
    let img = img.to_rgb8();
    if img.width() as usize != w || img.height() as usize != h {
        return;
    }
    for (d, s) in bgr.chunks_mut(3).zip(img.pixels()) {
        d[0] = s[2];
        d[1] = s[1];
        d[2] = s[0];
    }
}

/// One part's variation within reason: a few percent in size, its print's
/// colour a little off, and some wear on most.
pub fn draw_part<R: Rng>(rng: &mut R) -> PartVariation {
    let t = |rng: &mut R| rng.gen_range(0.88..1.12);
    PartVariation {
        scale: rng.gen_range(0.96..1.04),
        tint: [t(rng), t(rng), t(rng)],
        wear: if rng.gen_bool(0.6) {
            rng.gen_range(0.0..0.3)
        } else {
            0.0
        },
        seed: rng.r#gen(),
    }
}

/// A table's colours changed, the table only (not the parts or the clutter
/// on it): its channels swapped, its saturation changed and sometimes its
/// tones inverted, so that one picture stands for tables of other colours.
/// `dataset generate --recolour-tables` (stop 33): the network should tell
/// a part from the table by its shape and print, not by a colour the
/// training tables happen not to have.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recolour {
    /// output channel `k` (RGB) reads input channel `order[k]`
    pub order: [usize; 3],
    /// 0: grey, 1: as is, above 1: more saturated
    pub saturation: f32,
    /// tones inverted (`1 - c`) after the rest
    pub invert: bool,
}

impl Recolour {
    /// The identity.
    pub fn none() -> Recolour {
        Recolour {
            order: [0, 1, 2],
            saturation: 1.0,
            invert: false,
        }
    }

    /// One drawn at random: any of the six channel orders, a grey table in
    /// a fifth of them, and inverted tones in one in eight.
    pub fn draw<R: Rng>(rng: &mut R) -> Recolour {
        const ORDERS: [[usize; 3]; 6] = [
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ];
        let order = ORDERS[rng.gen_range(0..ORDERS.len())];
        let saturation = if rng.gen_bool(0.2) {
            0.0
        } else {
            rng.gen_range(0.5..1.4)
        };
        Recolour {
            order,
            saturation,
            invert: rng.gen_bool(0.125),
        }
    }

    /// The table colour `c` (RGB, 0..1) recoloured, still within 0..1.
    pub fn apply(&self, c: [f32; 3]) -> [f32; 3] {
        let p = [c[self.order[0]], c[self.order[1]], c[self.order[2]]];
        let y = 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
        let s = self.saturation;
        let mut out = [0.0f32; 3];
        for (o, v) in out.iter_mut().zip(p) {
            // at saturation 1 the colour itself, not a sum that rounds
            let w = if s == 1.0 {
                v
            } else {
                (y + s * (v - y)).clamp(0.0, 1.0)
            };
            *o = if self.invert { 1.0 - w } else { w };
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn flat(w: usize, h: usize, g: u8) -> Vec<u8> {
        vec![g; w * h * 3]
    }

    #[test]
    fn the_identity_leaves_the_frame_alone_and_exposure_scales_it() {
        let mut v = CameraVariation::none();
        let mut f = flat(8, 6, 100);
        v.apply(&mut f, 8, 6, 1);
        assert!(f.iter().all(|&b| b == 100));
        v.exposure = 1.5;
        v.gain = [1.0, 1.0, 0.5];
        v.apply(&mut f, 8, 6, 1);
        assert!(f.chunks(3).all(|p| p == [150, 150, 75]), "{:?}", &f[..3]);
    }

    #[test]
    fn a_gradient_brightens_one_side_and_darkens_the_other() {
        let v = CameraVariation {
            gradient: 0.3,
            ..CameraVariation::none()
        };
        let (w, h) = (40, 10);
        let mut f = flat(w, h, 100);
        v.apply(&mut f, w, h, 1);
        let row = 5 * w * 3;
        assert!(f[row] < 95, "left {}", f[row]);
        assert!(f[row + (w - 1) * 3] > 105, "right {}", f[row + (w - 1) * 3]);
    }

    #[test]
    fn drawn_variations_stay_within_reason_and_blur_and_jpeg_keep_the_mean() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..50 {
            let v = CameraVariation::draw(&mut rng, 64, 48);
            assert!((0.65..1.35).contains(&v.exposure));
            assert!(
                v.gain.iter().all(|g| (0.7..1.3).contains(g)),
                "{:?}",
                v.gain
            );
            let p = draw_part(&mut rng);
            assert!((0.96..1.04).contains(&p.scale));
        }
        let (w, h) = (32, 32);
        let mut f: Vec<u8> = (0..w * h * 3).map(|i| ((i / 3 % w) * 8) as u8).collect();
        let mean = |f: &[u8]| f.iter().map(|&b| b as f64).sum::<f64>() / f.len() as f64;
        let before = mean(&f);
        let ramp = f.clone();
        blur(&mut f, w, h, 1.0);
        // a linear ramp stays itself away from the edges; a step is smoothed
        for v in 4..h - 4 {
            for u in 4..w - 4 {
                let i = (v * w + u) * 3;
                assert!((f[i] as i32 - ramp[i] as i32).abs() <= 1, "({u}, {v})");
            }
        }
        let mut step: Vec<u8> = (0..w * h * 3)
            .map(|i| if i / 3 % w < 16 { 0 } else { 200 })
            .collect();
        blur(&mut step, w, h, 1.0);
        let at = |u: usize| step[(10 * w + u) * 3];
        assert!(at(15) > 20 && at(15) < 100 && at(16) > 100 && at(16) < 180);
        assert_eq!((at(8), at(24)), (0, 200));
        jpeg_round_trip(&mut f, w, h, 50);
        assert!((mean(&f) - before).abs() < 3.0);
    }

    #[test]
    fn a_recolour_swaps_greys_and_inverts_within_range() {
        let c = [0.8f32, 0.4, 0.1];
        assert_eq!(Recolour::none().apply(c), c);
        let swap = Recolour {
            order: [2, 1, 0],
            ..Recolour::none()
        };
        assert_eq!(swap.apply(c), [0.1, 0.4, 0.8]);
        let grey = Recolour {
            saturation: 0.0,
            ..Recolour::none()
        }
        .apply(c);
        assert!((grey[0] - grey[1]).abs() < 1e-6 && (grey[1] - grey[2]).abs() < 1e-6);
        let inv = Recolour {
            invert: true,
            ..Recolour::none()
        }
        .apply(c);
        assert!((inv[0] - 0.2).abs() < 1e-6 && (inv[2] - 0.9).abs() < 1e-6);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (mut greys, mut inverted, mut orders) = (0, 0, std::collections::HashSet::new());
        for _ in 0..400 {
            let r = Recolour::draw(&mut rng);
            greys += usize::from(r.saturation == 0.0);
            inverted += usize::from(r.invert);
            orders.insert(r.order);
            let out = r.apply([1.0, 0.0, 0.5]);
            assert!(
                out.iter().all(|v| (0.0..=1.0).contains(v)),
                "{r:?}: {out:?}"
            );
        }
        assert_eq!(orders.len(), 6);
        assert!((50..110).contains(&greys), "{greys}");
        assert!((25..80).contains(&inverted), "{inverted}");
    }
}
