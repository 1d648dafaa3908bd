//! The U-Net paper's schematic target images, rendered from labels.
//!
//! The network is trained to paint every object as two radial gradient
//! circles of its class colour on black: a big one and a small one, placed on
//! the object's long axis. Case 1 puts the big circle at one end and the small
//! one at the other; case 2 puts the big circle at the centre and the small
//! one at an end. This module is pure: it turns object labels (image pixels)
//! into a target image, and says where the circles of an object lie, so that
//! the dataset generator, the label importer and the circle locator's tests
//! all use one definition.
//!
//! Pixel convention everywhere in `vision`: the image frame, u to the right,
//! v down, and pixel (u, v) = (column, row) has its centre at integer
//! coordinates (OpenCV's convention).

use serde::{Deserialize, Serialize};

/// Which of the paper's two target layouts (1 or 2 in files).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(into = "u32", try_from = "u32")]
pub enum TargetCase {
    /// big circle at one end, small circle at the other end
    One,
    /// big circle at the centre, small circle at one end
    Two,
}

impl TargetCase {
    /// The case from its number in the paper (1 or 2).
    pub fn from_number(n: u32) -> Option<TargetCase> {
        match n {
            1 => Some(TargetCase::One),
            2 => Some(TargetCase::Two),
            _ => None,
        }
    }

    /// The paper's number of the case (1 or 2).
    pub fn number(self) -> u32 {
        match self {
            TargetCase::One => 1,
            TargetCase::Two => 2,
        }
    }
}

impl From<TargetCase> for u32 {
    fn from(c: TargetCase) -> u32 {
        c.number()
    }
}

impl TryFrom<u32> for TargetCase {
    type Error = String;
    fn try_from(n: u32) -> Result<TargetCase, String> {
        TargetCase::from_number(n).ok_or_else(|| format!("target case {n}: must be 1 or 2"))
    }
}

/// Geometry of the target circles (pixels of the image the target is drawn at).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TargetSpec {
    pub case: TargetCase,
    /// radius of the big circle (px): intensity falls linearly from 1 at the
    /// centre to 0 at this radius
    pub big_radius_px: f64,
    /// radius of the small circle (px)
    pub small_radius_px: f64,
    /// where on the axis the end circles sit, as a fraction of the way from
    /// the object's centre to its end point (1 = at the end point)
    pub end_fraction: f64,
}

impl Default for TargetSpec {
    fn default() -> Self {
        TargetSpec {
            case: TargetCase::Two,
            big_radius_px: 7.0,
            small_radius_px: 4.0,
            end_fraction: 0.7,
        }
    }
}

impl TargetSpec {
    /// Centres of the big and the small circle of an object whose centre is
    /// `center_px` and whose end point (the end the angle points to) is
    /// `end_px`, both in target pixels.
    pub fn circles(&self, center_px: [f64; 2], end_px: [f64; 2]) -> ([f64; 2], [f64; 2]) {
        let f = self.end_fraction;
        let small = [
            center_px[0] + f * (end_px[0] - center_px[0]),
            center_px[1] + f * (end_px[1] - center_px[1]),
        ];
        let big = match self.case {
            TargetCase::Two => center_px,
            TargetCase::One => [
                center_px[0] - f * (end_px[0] - center_px[0]),
                center_px[1] - f * (end_px[1] - center_px[1]),
            ],
        };
        (big, small)
    }

    /// Distance between the two circle centres of an object whose centre to
    /// end distance is `half_length_px`.
    pub fn circle_distance(&self, half_length_px: f64) -> f64 {
        match self.case {
            TargetCase::Two => self.end_fraction * half_length_px,
            TargetCase::One => 2.0 * self.end_fraction * half_length_px,
        }
    }
}

/// One object to draw: its class index and its axis in target pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetObject {
    /// index into the class colour list
    pub class: usize,
    /// object centre (px)
    pub center_px: [f64; 2],
    /// end point of the long axis the angle points to (px)
    pub end_px: [f64; 2],
}

/// A 3-channel float image stored channel-major (C, H, W), values in 0..=1.
/// It is the layout of the network's input and output tensors.
#[derive(Debug, Clone, PartialEq)]
pub struct ChwImage {
    pub width: usize,
    pub height: usize,
    /// `3 * height * width` values: plane R, then G, then B
    pub data: Vec<f32>,
}

impl ChwImage {
    /// A black image.
    pub fn black(width: usize, height: usize) -> ChwImage {
        ChwImage {
            width,
            height,
            data: vec![0.0; 3 * width * height],
        }
    }

    /// The value of channel `c` at pixel (u, v).
    pub fn get(&self, c: usize, u: usize, v: usize) -> f32 {
        self.data[(c * self.height + v) * self.width + u]
    }

    /// As an 8-bit RGB image (values clamped to 0..=1 and rounded).
    pub fn to_rgb8(&self) -> image::RgbImage {
        let plane = self.width * self.height;
        image::RgbImage::from_fn(self.width as u32, self.height as u32, |u, v| {
            let i = v as usize * self.width + u as usize;
            let px = |c: usize| (self.data[c * plane + i].clamp(0.0, 1.0) * 255.0).round() as u8;
            image::Rgb([px(0), px(1), px(2)])
        })
    }

    /// From an 8-bit RGB image (0..=255 to 0..=1).
    pub fn from_rgb8(img: &image::RgbImage) -> ChwImage {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let mut out = ChwImage::black(w, h);
        let plane = w * h;
        for (u, v, p) in img.enumerate_pixels() {
            let i = v as usize * w + u as usize;
            for c in 0..3 {
                out.data[c * plane + i] = f32::from(p.0[c]) / 255.0;
            }
        }
        out
    }
}

/// Render the target image of `objects` at `width` x `height` pixels.
///
/// Every circle is a cone of intensity `1 - r / R` (r: distance of the pixel
/// centre from the circle centre, R: its radius) in its class colour
/// (`colours[class]`, RGB 0..=255). Where circles overlap, the brighter one
/// wins, so every pixel is one class colour times one intensity, which is
/// what the locator decodes. Objects with a class outside `colours` are
/// skipped.
pub fn render_target(
    width: usize,
    height: usize,
    spec: &TargetSpec,
    colours: &[[u8; 3]],
    objects: &[TargetObject],
) -> ChwImage {
    let mut best = vec![0.0f32; width * height];
    let mut class_of = vec![usize::MAX; width * height];
    for obj in objects {
        if obj.class >= colours.len() {
            continue;
        }
        let (big, small) = spec.circles(obj.center_px, obj.end_px);
        for (c, r) in [(big, spec.big_radius_px), (small, spec.small_radius_px)] {
            paint_cone(width, height, c, r, obj.class, &mut best, &mut class_of);
        }
    }
    let mut out = ChwImage::black(width, height);
    let plane = width * height;
    for i in 0..plane {
        let k = class_of[i];
        if k == usize::MAX {
            continue;
        }
        for (c, &col) in colours[k].iter().enumerate() {
            out.data[c * plane + i] = best[i] * f32::from(col) / 255.0;
        }
    }
    out
}

fn paint_cone(
    width: usize,
    height: usize,
    c: [f64; 2],
    r: f64,
    class: usize,
    best: &mut [f32],
    class_of: &mut [usize],
) {
    if r.is_nan() || r <= 0.0 || !c[0].is_finite() || !c[1].is_finite() {
        return;
    }
    let u0 = (c[0] - r).floor().max(0.0) as usize;
    let v0 = (c[1] - r).floor().max(0.0) as usize;
    let u1 = (c[0] + r).ceil().min(width as f64 - 1.0);
    let v1 = (c[1] + r).ceil().min(height as f64 - 1.0);
    if u1 < 0.0 || v1 < 0.0 {
        return;
    }
    let (u1, v1) = (u1 as usize, v1 as usize);
    for v in v0..=v1 {
        for u in u0..=u1 {
            let d = (u as f64 - c[0]).hypot(v as f64 - c[1]);
            let t = (1.0 - d / r) as f32;
            let i = v * width + u;
            if t > best[i] {
                best[i] = t;
                class_of[i] = class;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn case_two_puts_the_big_circle_at_the_centre() {
        let spec = TargetSpec {
            case: TargetCase::Two,
            ..TargetSpec::default()
        };
        let (big, small) = spec.circles([50.0, 40.0], [60.0, 40.0]);
        assert_eq!(big, [50.0, 40.0]);
        assert!((small[0] - 57.0).abs() < 1e-12 && small[1] == 40.0);
        assert!((spec.circle_distance(10.0) - 7.0).abs() < 1e-12);
    }

    #[test]
    fn case_one_puts_the_circles_at_both_ends() {
        let spec = TargetSpec {
            case: TargetCase::One,
            ..TargetSpec::default()
        };
        let (big, small) = spec.circles([50.0, 40.0], [50.0, 30.0]);
        assert!((big[1] - 47.0).abs() < 1e-12 && big[0] == 50.0);
        assert!((small[1] - 33.0).abs() < 1e-12);
        assert!((spec.circle_distance(10.0) - 14.0).abs() < 1e-12);
    }

    #[test]
    fn render_peaks_in_the_class_colour_at_the_circle_centres() {
        let spec = TargetSpec::default();
        let colours = [[255, 0, 0], [255, 255, 0]];
        let img = render_target(
            64,
            48,
            &spec,
            &colours,
            &[TargetObject {
                class: 1,
                center_px: [20.0, 20.0],
                end_px: [30.0, 20.0],
            }],
        );
        // big circle centre: full yellow
        assert_eq!(img.get(0, 20, 20), 1.0);
        assert_eq!(img.get(1, 20, 20), 1.0);
        assert_eq!(img.get(2, 20, 20), 0.0);
        // small circle centre at 20 + 0.7 * 10 = 27
        assert_eq!(img.get(0, 27, 20), 1.0);
        // half way out of the big circle (3.5 px above its centre)
        let up = img.get(0, 20, 17);
        assert!((up - (1.0 - 3.0 / 7.0) as f32).abs() < 1e-6, "{up}");
        // far away: black
        assert_eq!(img.get(0, 60, 40), 0.0);
        let rgb = img.to_rgb8();
        assert_eq!(rgb.get_pixel(20, 20).0, [255, 255, 0]);
        let back = ChwImage::from_rgb8(&rgb);
        assert!((back.get(0, 20, 17) - up).abs() < 1.0 / 255.0);
    }

    #[test]
    fn overlapping_circles_keep_the_brighter_class() {
        let spec = TargetSpec::default();
        let colours = [[255, 0, 0], [0, 255, 0]];
        let objs = [
            TargetObject {
                class: 0,
                center_px: [20.0, 20.0],
                end_px: [20.0, 8.0],
            },
            TargetObject {
                class: 1,
                center_px: [30.0, 20.0],
                end_px: [30.0, 8.0],
            },
        ];
        let img = render_target(64, 48, &spec, &colours, &objs);
        // at u = 24 the red cone is at 1 - 4/7, the green at 1 - 6/7
        assert!(img.get(0, 24, 20) > 0.4 && img.get(1, 24, 20) == 0.0);
        assert!(img.get(1, 26, 20) > 0.4 && img.get(0, 26, 20) == 0.0);
    }

    #[test]
    fn circles_at_the_border_are_clipped_not_panicking() {
        let spec = TargetSpec::default();
        let img = render_target(
            16,
            16,
            &spec,
            &[[0, 0, 255]],
            &[
                TargetObject {
                    class: 0,
                    center_px: [-3.0, 15.5],
                    end_px: [-10.0, 30.0],
                },
                TargetObject {
                    class: 5,
                    center_px: [8.0, 8.0],
                    end_px: [9.0, 8.0],
                },
            ],
        );
        assert!(img.get(2, 0, 15) > 0.0);
        assert_eq!(img.get(2, 8, 8), 0.0, "unknown class is skipped");
    }
}
