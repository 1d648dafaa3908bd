//! The gradient-circle locator: from a U-Net output image (the paper's
//! schematic: two radial gradient circles per object, in its class colour, on
//! black) to object centres and rotations.
//!
//! Pure (no I/O, no clock) and independent of the network, so it is tested on
//! rendered targets with exact positions. Steps:
//! 1. each pixel is decoded to the class whose colour explains it best
//!    (least residual of `pixel = t * colour`) and an intensity `t`;
//! 2. per class, local maxima above a threshold, with non-maximum suppression;
//! 3. sub-pixel centres by a mean shift with a smooth kernel over the cone's
//!    top (the intensity-weighted centroid of a symmetric window converges to
//!    the cone's apex);
//! 4. the radius from a line fit of intensity against distance (a cone of
//!    radius R falls as `a (1 - r / R)`), which tells big from small;
//! 5. each big circle is paired with a small one of the same class at the
//!    expected distance (closest to the middle of the expected range first);
//!    peaks left unpaired are dropped, never guessed.
//!
//! Coordinates are those of the image given (u right, v down, pixel centres
//! at integers); angles are in radians, `atan2(dv, du)` of the direction from
//! the big circle to the small one.

use crate::vision::targets::{TargetCase, TargetSpec};

/// A borrowed 3-channel float image, channel-major (C, H, W).
#[derive(Debug, Clone, Copy)]
pub struct ChwView<'a> {
    pub width: usize,
    pub height: usize,
    pub data: &'a [f32],
}

impl crate::vision::targets::ChwImage {
    /// Borrow as a [`ChwView`].
    pub fn view(&self) -> ChwView<'_> {
        ChwView {
            width: self.width,
            height: self.height,
            data: &self.data,
        }
    }
}

/// Errors of the locator: only malformed input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CircleError {
    #[error("image data has {len} values, expected 3 x {height} x {width} = {expected}")]
    BadLength {
        len: usize,
        width: usize,
        height: usize,
        expected: usize,
    },
    #[error("class {class}: expected circle distance range [{min}, {max}] px is not a valid range")]
    BadDistance { class: usize, min: f64, max: f64 },
    #[error("{count} class colours but {ranges} distance ranges; give one range per class")]
    ClassCount { count: usize, ranges: usize },
}

/// Settings of the locator.
#[derive(Debug, Clone, PartialEq)]
pub struct LocatorParams {
    /// the target layout the network was trained on (case, radii in px of
    /// the image given to the locator)
    pub spec: TargetSpec,
    /// class colours (RGB 0..=255), index = class
    pub colours: Vec<[u8; 3]>,
    /// per class: the range of distances (px) between the big and the small
    /// circle centre of one object
    pub pair_distance_px: Vec<[f64; 2]>,
    /// a local maximum counts when its intensity is at least this (0..1)
    pub peak_threshold: f32,
    /// pixels whose brightest channel is below this are background
    pub background: f32,
    /// the mean shift's window radius as a fraction of the circle's radius
    pub window_fraction: f64,
}

impl LocatorParams {
    /// Parameters with the default thresholds.
    pub fn new(
        spec: TargetSpec,
        colours: Vec<[u8; 3]>,
        pair_distance_px: Vec<[f64; 2]>,
    ) -> LocatorParams {
        LocatorParams {
            spec,
            colours,
            pair_distance_px,
            peak_threshold: 0.4,
            background: 0.05,
            window_fraction: 0.8,
        }
    }
}

/// One refined circle peak.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CirclePeak {
    pub class: usize,
    /// sub-pixel centre (px)
    pub center_px: [f64; 2],
    /// intensity at the peak pixel (0..1)
    pub peak: f32,
    /// estimated radius (px)
    pub radius_px: f64,
    /// true when the radius says big circle
    pub big: bool,
}

/// One located object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircleObject {
    pub class: usize,
    /// object centre (px): the big circle (case 2) or the midpoint of the
    /// two circles (case 1)
    pub center_px: [f64; 2],
    /// rotation: `atan2(dv, du)` of big -> small circle (radians, image frame)
    pub angle_rad: f64,
    pub big_px: [f64; 2],
    pub small_px: [f64; 2],
    /// the weaker of the two peak intensities (0..1)
    pub score: f32,
}

const NONE: u8 = u8::MAX;

/// Per-pixel class and intensity decoded from the colours.
struct Decoded {
    width: usize,
    height: usize,
    class: Vec<u8>,
    value: Vec<f32>,
}

impl Decoded {
    /// Intensity of `class` at (u, v), 0 where another class or background.
    fn at(&self, class: u8, u: isize, v: isize) -> f32 {
        if u < 0 || v < 0 || u >= self.width as isize || v >= self.height as isize {
            return 0.0;
        }
        let i = v as usize * self.width + u as usize;
        if self.class[i] == class {
            self.value[i]
        } else {
            0.0
        }
    }
}

fn decode(img: &ChwView<'_>, params: &LocatorParams) -> Decoded {
    let plane = img.width * img.height;
    let cols: Vec<[f32; 3]> = params
        .colours
        .iter()
        .map(|c| [c[0], c[1], c[2]].map(|x| f32::from(x) / 255.0))
        .collect();
    let norms: Vec<f32> = cols.iter().map(|k| k.iter().map(|x| x * x).sum()).collect();
    let mut class = vec![NONE; plane];
    let mut value = vec![0.0f32; plane];
    for i in 0..plane {
        let o = [img.data[i], img.data[plane + i], img.data[2 * plane + i]];
        if o[0].max(o[1]).max(o[2]) < params.background {
            continue;
        }
        let mut best = (f32::INFINITY, NONE, 0.0f32);
        for (k, col) in cols.iter().enumerate() {
            if norms[k] <= 0.0 || k >= NONE as usize {
                continue;
            }
            let t = ((o[0] * col[0] + o[1] * col[1] + o[2] * col[2]) / norms[k]).max(0.0);
            let r = (0..3).map(|c| (o[c] - t * col[c]).powi(2)).sum::<f32>();
            if r < best.0 {
                best = (r, k as u8, t);
            }
        }
        class[i] = best.1;
        value[i] = best.2;
    }
    Decoded {
        width: img.width,
        height: img.height,
        class,
        value,
    }
}

fn check(img: &ChwView<'_>, params: &LocatorParams) -> Result<(), CircleError> {
    let expected = 3 * img.width * img.height;
    if img.data.len() != expected {
        return Err(CircleError::BadLength {
            len: img.data.len(),
            width: img.width,
            height: img.height,
            expected,
        });
    }
    if params.pair_distance_px.len() != params.colours.len() {
        return Err(CircleError::ClassCount {
            count: params.colours.len(),
            ranges: params.pair_distance_px.len(),
        });
    }
    for (class, r) in params.pair_distance_px.iter().enumerate() {
        if !(r[0].is_finite() && r[1].is_finite() && r[0] >= 0.0 && r[1] > r[0]) {
            return Err(CircleError::BadDistance {
                class,
                min: r[0],
                max: r[1],
            });
        }
    }
    Ok(())
}

/// Find, refine and classify (big / small) the circle peaks of every class.
pub fn find_peaks(
    img: &ChwView<'_>,
    params: &LocatorParams,
) -> Result<Vec<CirclePeak>, CircleError> {
    check(img, params)?;
    let d = decode(img, params);
    Ok(peaks_of(&d, params))
}

fn peaks_of(d: &Decoded, params: &LocatorParams) -> Vec<CirclePeak> {
    let (w, h) = (d.width as isize, d.height as isize);
    // 1. local maxima (ties broken by raster order so a plateau gives one)
    let mut raw: Vec<(u8, isize, isize, f32)> = Vec::new();
    for v in 0..h {
        for u in 0..w {
            let i = (v * w + u) as usize;
            let k = d.class[i];
            let val = d.value[i];
            if k == NONE || val < params.peak_threshold {
                continue;
            }
            let mut is_max = true;
            'n: for dv in -1..=1isize {
                for du in -1..=1isize {
                    if du == 0 && dv == 0 {
                        continue;
                    }
                    let n = d.at(k, u + du, v + dv);
                    let before = dv < 0 || (dv == 0 && du < 0);
                    if n > val || (before && n == val) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                raw.push((k, u, v, val));
            }
        }
    }
    // 2. non-maximum suppression within a small circle's radius, per class
    raw.sort_by(|a, b| b.3.total_cmp(&a.3));
    let nms = params.spec.small_radius_px.max(1.0);
    let mut kept: Vec<(u8, isize, isize, f32)> = Vec::new();
    for p in raw {
        let close = kept
            .iter()
            .any(|q| q.0 == p.0 && ((q.1 - p.1) as f64).hypot((q.2 - p.2) as f64) < nms);
        if !close {
            kept.push(p);
        }
    }
    // 3. + 4. refine and classify
    let rs = params.spec.small_radius_px;
    let rb = params.spec.big_radius_px;
    let split = (rs * rb).sqrt();
    kept.iter()
        .map(|&(k, u, v, val)| {
            let start = [u as f64, v as f64];
            let wf = params.window_fraction;
            let c = mean_shift(d, k, start, wf * rs);
            let radius = fit_radius(d, k, c, 0.8 * rs);
            let big = radius > split;
            // a big circle's wider top gives a steadier centre
            let c = if big { mean_shift(d, k, c, wf * rb) } else { c };
            CirclePeak {
                class: k as usize,
                center_px: c,
                peak: val,
                radius_px: radius,
                big,
            }
        })
        .collect()
}

/// Mean shift with the kernel `(1 - s^2)^2` (s = distance / `rho`), weights =
/// the class intensity. Converges to the apex of a symmetric cone.
fn mean_shift(d: &Decoded, k: u8, start: [f64; 2], rho: f64) -> [f64; 2] {
    let rho = rho.max(1.0);
    let mut c = start;
    for _ in 0..30 {
        let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
        let u0 = (c[0] - rho).floor() as isize;
        let v0 = (c[1] - rho).floor() as isize;
        let u1 = (c[0] + rho).ceil() as isize;
        let v1 = (c[1] + rho).ceil() as isize;
        for v in v0..=v1 {
            for u in u0..=u1 {
                let val = d.at(k, u, v) as f64;
                if val <= 0.0 {
                    continue;
                }
                let s2 = ((u as f64 - c[0]).powi(2) + (v as f64 - c[1]).powi(2)) / (rho * rho);
                if s2 >= 1.0 {
                    continue;
                }
                let wgt = val * (1.0 - s2).powi(2);
                sw += wgt;
                su += wgt * u as f64;
                sv += wgt * v as f64;
            }
        }
        if sw <= 0.0 {
            return c;
        }
        let next = [su / sw, sv / sw];
        // a step is bounded: a peak does not wander off to a neighbour
        let step = (next[0] - start[0]).hypot(next[1] - start[1]);
        if step > rho {
            return c;
        }
        let moved = (next[0] - c[0]).hypot(next[1] - c[1]);
        c = next;
        if moved < 1e-5 {
            break;
        }
    }
    c
}

/// Radius of a cone from the line fit `I = a - b r` over pixels within `rho`.
fn fit_radius(d: &Decoded, k: u8, c: [f64; 2], rho: f64) -> f64 {
    let rho = rho.max(1.5);
    let (mut n, mut sr, mut si, mut srr, mut sri) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let u0 = (c[0] - rho).floor() as isize;
    let v0 = (c[1] - rho).floor() as isize;
    let u1 = (c[0] + rho).ceil() as isize;
    let v1 = (c[1] + rho).ceil() as isize;
    for v in v0..=v1 {
        for u in u0..=u1 {
            let r = (u as f64 - c[0]).hypot(v as f64 - c[1]);
            if r > rho {
                continue;
            }
            let i = d.at(k, u, v) as f64;
            n += 1.0;
            sr += r;
            si += i;
            srr += r * r;
            sri += r * i;
        }
    }
    let den = n * srr - sr * sr;
    if n < 3.0 || den.abs() < 1e-12 {
        return 0.0;
    }
    let b = -(n * sri - sr * si) / den;
    let a = (si + b * sr) / n;
    if b <= 1e-9 {
        return f64::INFINITY;
    }
    a / b
}

/// Locate objects: peaks, then big-small pairs of one class at the expected
/// distance. Unpaired peaks are dropped.
pub fn locate_circles(
    img: &ChwView<'_>,
    params: &LocatorParams,
) -> Result<Vec<CircleObject>, CircleError> {
    let peaks = find_peaks(img, params)?;
    Ok(pair_peaks(&peaks, params))
}

/// Pair big and small peaks (see [`locate_circles`]).
pub fn pair_peaks(peaks: &[CirclePeak], params: &LocatorParams) -> Vec<CircleObject> {
    pair_peaks_and_rest(peaks, params).0
}

/// [`pair_peaks`], and the peaks it paired with none: circles the network
/// painted alone (the part's other end hidden, or painted too faint).
pub fn pair_peaks_and_rest(
    peaks: &[CirclePeak],
    params: &LocatorParams,
) -> (Vec<CircleObject>, Vec<CirclePeak>) {
    let mut cands: Vec<(f64, usize, usize)> = Vec::new();
    for (bi, b) in peaks.iter().enumerate().filter(|(_, p)| p.big) {
        let Some(range) = params.pair_distance_px.get(b.class) else {
            continue;
        };
        let mid = 0.5 * (range[0] + range[1]);
        let half = 0.5 * (range[1] - range[0]);
        for (si, s) in peaks.iter().enumerate() {
            if s.big || s.class != b.class {
                continue;
            }
            let dist = (s.center_px[0] - b.center_px[0]).hypot(s.center_px[1] - b.center_px[1]);
            if dist >= range[0] && dist <= range[1] {
                cands.push(((dist - mid).abs() / half.max(1e-9), bi, si));
            }
        }
    }
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut used = vec![false; peaks.len()];
    let mut out = Vec::new();
    for (_, bi, si) in cands {
        if used[bi] || used[si] {
            continue;
        }
        used[bi] = true;
        used[si] = true;
        let (b, s) = (peaks[bi], peaks[si]);
        let center_px = match params.spec.case {
            TargetCase::Two => b.center_px,
            TargetCase::One => [
                0.5 * (b.center_px[0] + s.center_px[0]),
                0.5 * (b.center_px[1] + s.center_px[1]),
            ],
        };
        out.push(CircleObject {
            class: b.class,
            center_px,
            angle_rad: (s.center_px[1] - b.center_px[1]).atan2(s.center_px[0] - b.center_px[0]),
            big_px: b.center_px,
            small_px: s.center_px,
            score: b.peak.min(s.peak),
        });
    }
    let rest = peaks
        .iter()
        .zip(&used)
        .filter(|(_, u)| !**u)
        .map(|(p, _)| *p)
        .collect();
    (out, rest)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::targets::{TargetObject, render_target};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const COLOURS: [[u8; 3]; 4] = [[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0]];
    const HALF_LEN: f64 = 18.0;

    fn params(case: TargetCase) -> LocatorParams {
        let spec = TargetSpec {
            case,
            ..TargetSpec::default()
        };
        let d = spec.circle_distance(HALF_LEN);
        LocatorParams::new(spec, COLOURS.to_vec(), vec![[0.8 * d, 1.2 * d]; 4])
    }

    fn obj(class: usize, c: [f64; 2], angle: f64) -> TargetObject {
        TargetObject {
            class,
            center_px: c,
            end_px: [c[0] + HALF_LEN * angle.cos(), c[1] + HALF_LEN * angle.sin()],
        }
    }

    fn ang_err(a: f64, b: f64) -> f64 {
        let d = (a - b).rem_euclid(std::f64::consts::TAU);
        d.min(std::f64::consts::TAU - d)
    }

    /// Match every object to a located one of its class; return the worst
    /// centre error (px) and angle error (rad); panic if one is missing.
    fn worst(found: &[CircleObject], objs: &[TargetObject]) -> (f64, f64) {
        let (mut ce, mut ae) = (0.0f64, 0.0f64);
        for o in objs {
            let a = (o.end_px[1] - o.center_px[1]).atan2(o.end_px[0] - o.center_px[0]);
            let f = found
                .iter()
                .filter(|f| f.class == o.class)
                .min_by(|x, y| {
                    let dx =
                        (x.center_px[0] - o.center_px[0]).hypot(x.center_px[1] - o.center_px[1]);
                    let dy =
                        (y.center_px[0] - o.center_px[0]).hypot(y.center_px[1] - o.center_px[1]);
                    dx.total_cmp(&dy)
                })
                .unwrap_or_else(|| panic!("object {o:?} not found in {found:?}"));
            ce = ce.max((f.center_px[0] - o.center_px[0]).hypot(f.center_px[1] - o.center_px[1]));
            ae = ae.max(ang_err(f.angle_rad, a));
        }
        (ce, ae)
    }

    fn scene(rng: &mut ChaCha8Rng, n: usize, w: f64, h: f64) -> Vec<TargetObject> {
        let mut objs: Vec<TargetObject> = Vec::new();
        while objs.len() < n {
            let c = [rng.gen_range(25.0..w - 25.0), rng.gen_range(25.0..h - 25.0)];
            if objs.iter().all(|o| {
                (o.center_px[0] - c[0]).hypot(o.center_px[1] - c[1]) > 2.0 * HALF_LEN + 4.0
            }) {
                let class = rng.gen_range(0..4);
                objs.push(obj(
                    class,
                    c,
                    rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI),
                ));
            }
        }
        objs
    }

    #[test]
    fn exact_positions_on_rendered_targets_both_cases() {
        for case in [TargetCase::One, TargetCase::Two] {
            let p = params(case);
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            for _ in 0..20 {
                let objs = scene(&mut rng, 4, 288.0, 288.0);
                let img = render_target(288, 288, &p.spec, &COLOURS, &objs);
                let found = locate_circles(&img.view(), &p).expect("valid input");
                assert_eq!(found.len(), objs.len(), "{case:?}: {found:?}");
                let (ce, ae) = worst(&found, &objs);
                assert!(ce < 0.02, "{case:?}: centre error {ce} px");
                assert!(
                    ae.to_degrees() < 0.1,
                    "{case:?}: angle error {} deg",
                    ae.to_degrees()
                );
            }
        }
    }

    #[test]
    fn no_bias_over_sub_pixel_phases() {
        // the angle target needs centres good to a few hundredths of a pixel:
        // the locator's own error must be far below that at every phase
        for case in [TargetCase::One, TargetCase::Two] {
            let p = params(case);
            let (mut ce, mut ae) = (0.0f64, 0.0f64);
            for i in 0..8 {
                for j in 0..8 {
                    let c = [60.0 + i as f64 / 8.0, 50.0 + j as f64 / 8.0];
                    let a = 0.37 * (i * 8 + j) as f64;
                    let objs = [obj(0, c, a)];
                    let img = render_target(120, 100, &p.spec, &COLOURS, &objs);
                    let found = locate_circles(&img.view(), &p).expect("valid input");
                    assert_eq!(found.len(), 1, "{case:?} {c:?}: {found:?}");
                    let (e, ea) = worst(&found, &objs);
                    ce = ce.max(e);
                    ae = ae.max(ea);
                }
            }
            assert!(ce < 0.01, "{case:?}: centre error {ce} px");
            // worst case here 0.074 deg (case 2, circles 12.6 px apart: the
            // small circle's 4 px cone is off by up to ~0.016 px); the issue's
            // whole budget is 0.1 deg, so the locator must stay below it
            assert!(ae.to_degrees() < 0.1, "{case:?}: angle {}", ae.to_degrees());
        }
    }

    #[test]
    fn a_haze_under_the_cones_does_not_move_them() {
        // network outputs are rarely black between circles: a uniform haze
        // of the class colour (above the background level) is symmetric
        // about each apex, so the centres stay put
        let p = params(TargetCase::Two);
        let objs = [obj(3, [70.3, 60.6], 0.8), obj(3, [130.7, 62.2], -2.1)];
        let mut img = render_target(200, 120, &p.spec, &COLOURS, &objs);
        let plane = 200 * 120;
        for i in 0..plane {
            for c in 0..2 {
                // yellow = red + green
                let x = &mut img.data[c * plane + i];
                *x = (*x + 0.1).min(1.0);
            }
        }
        let found = locate_circles(&img.view(), &p).expect("valid input");
        assert_eq!(found.len(), 2, "{found:?}");
        let (ce, ae) = worst(&found, &objs);
        assert!(ce < 0.02, "centre error {ce} px");
        assert!(ae.to_degrees() < 0.1, "angle {}", ae.to_degrees());
    }

    #[test]
    fn peaks_are_told_apart_by_radius() {
        let p = params(TargetCase::Two);
        let objs = [obj(2, [100.3, 80.7], 0.4)];
        let img = render_target(200, 160, &p.spec, &COLOURS, &objs);
        let peaks = find_peaks(&img.view(), &p).expect("valid input");
        assert_eq!(peaks.len(), 2);
        let big = peaks.iter().find(|q| q.big).expect("a big peak");
        let small = peaks.iter().find(|q| !q.big).expect("a small peak");
        assert!((big.radius_px - 7.0).abs() < 0.3, "{big:?}");
        assert!((small.radius_px - 4.0).abs() < 0.3, "{small:?}");
        assert_eq!(big.class, 2);
    }

    #[test]
    fn noise_costs_little_accuracy() {
        for case in [TargetCase::One, TargetCase::Two] {
            let p = params(case);
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            for _ in 0..10 {
                let objs = scene(&mut rng, 4, 288.0, 288.0);
                let mut img = render_target(288, 288, &p.spec, &COLOURS, &objs);
                for x in img.data.iter_mut() {
                    // uniform noise of +-0.05 (sigma about 0.03)
                    *x = (*x + rng.gen_range(-0.05f32..0.05)).clamp(0.0, 1.0);
                }
                let found = locate_circles(&img.view(), &p).expect("valid input");
                assert_eq!(found.len(), objs.len(), "{case:?}: {found:?}");
                let (ce, ae) = worst(&found, &objs);
                assert!(ce < 0.25, "{case:?}: centre error {ce} px");
                assert!(ae.to_degrees() < 2.0, "{case:?}: angle {}", ae.to_degrees());
            }
        }
    }

    #[test]
    fn touching_objects_of_one_class_and_of_two() {
        for case in [TargetCase::One, TargetCase::Two] {
            let p = params(case);
            for classes in [[0, 0], [0, 3], [1, 3]] {
                // side by side, parallel, circles touching
                let gap = p.spec.big_radius_px * 2.0;
                let objs = [
                    obj(classes[0], [100.2, 100.4], 0.0),
                    obj(classes[1], [100.2, 100.4 + gap], 0.0),
                ];
                let img = render_target(220, 220, &p.spec, &COLOURS, &objs);
                let found = locate_circles(&img.view(), &p).expect("valid input");
                assert_eq!(found.len(), 2, "{case:?} {classes:?}: {found:?}");
                let (ce, ae) = worst(&found, &objs);
                assert!(ce < 0.05, "{case:?} {classes:?}: centre error {ce}");
                assert!(
                    ae.to_degrees() < 0.3,
                    "{case:?} {classes:?}: {}",
                    ae.to_degrees()
                );
            }
        }
    }

    #[test]
    fn crowded_table_of_one_class() {
        // a 3 x 3 grid of same-class objects at alternating angles, their
        // circles a pixel apart
        for case in [TargetCase::One, TargetCase::Two] {
            let p = params(case);
            let mut objs = Vec::new();
            for i in 0..3 {
                for j in 0..3 {
                    let c = [60.0 + 40.5 * i as f64, 60.0 + 16.3 * j as f64];
                    let a = if (i + j) % 2 == 0 {
                        0.02
                    } else {
                        std::f64::consts::PI - 0.02
                    };
                    objs.push(obj(1, c, a));
                }
            }
            let img = render_target(240, 160, &p.spec, &COLOURS, &objs);
            let found = locate_circles(&img.view(), &p).expect("valid input");
            assert_eq!(found.len(), 9, "{case:?}: {found:?}");
            let (ce, ae) = worst(&found, &objs);
            assert!(ce < 0.1, "{case:?}: centre error {ce}");
            assert!(ae.to_degrees() < 0.5, "{case:?}: {}", ae.to_degrees());
        }
    }

    /// A part of class 0 whose big circle is at about (50, 50) and whose
    /// small one lies off the image.
    fn lone_big(p: &LocatorParams) -> TargetObject {
        let (big, _) = p.spec.circles([50.0, 50.0], [68.0, 50.0]);
        TargetObject {
            class: 0,
            center_px: big,
            end_px: [big[0] - 60.0, -100.0],
        }
    }

    #[test]
    fn unpaired_and_misplaced_peaks_are_dropped() {
        let p = params(TargetCase::Two);
        // a lone big circle: drawn as an object whose small circle is off the image
        let lone = lone_big(&p);
        // a big and a small of different classes at the right distance
        let a = obj(1, [150.0, 60.0], 0.0);
        let b = obj(2, [150.0, 60.0], 0.0);
        let mut img = render_target(200, 120, &p.spec, &COLOURS, &[lone]);
        let ab = render_target(200, 120, &p.spec, &COLOURS, &[a, b]);
        // keep only a's big circle and b's small circle
        let plane = 200 * 120;
        for v in 0..120 {
            for u in 120..200 {
                let i = v * 200 + u;
                for c in 0..3 {
                    let near_big = (u as f64 - 150.0).hypot(v as f64 - 60.0) < 8.0;
                    let want = if near_big { c == 1 } else { c == 2 };
                    if want {
                        img.data[c * plane + i] = ab.data[c * plane + i];
                    }
                }
            }
        }
        let found = locate_circles(&img.view(), &p).expect("valid input");
        assert!(found.is_empty(), "{found:?}");
        // and a right pair at twice the expected distance is dropped too
        let far = TargetObject {
            class: 3,
            center_px: [100.0, 60.0],
            end_px: [100.0 + 2.0 * HALF_LEN, 60.0],
        };
        let img = render_target(200, 120, &p.spec, &COLOURS, &[far]);
        assert!(locate_circles(&img.view(), &p).expect("valid").is_empty());
    }

    #[test]
    fn the_peaks_left_unpaired_are_returned_with_the_pairs() {
        let p = params(TargetCase::Two);
        // a lone big circle (its small one off the image) and a whole part
        let lone = lone_big(&p);
        let whole = obj(2, [140.0, 70.0], 0.5);
        let img = render_target(200, 120, &p.spec, &COLOURS, &[lone, whole]);
        let peaks = find_peaks(&img.view(), &p).expect("valid input");
        let (pairs, rest) = pair_peaks_and_rest(&peaks, &p);
        assert_eq!(pairs.len(), 1, "{pairs:?}");
        assert_eq!(pairs[0].class, 2);
        assert_eq!(rest.len(), 1, "{rest:?}");
        let r = rest[0];
        assert!(r.big && r.class == 0, "{r:?}");
        assert!(
            (r.center_px[0] - lone.center_px[0]).hypot(r.center_px[1] - lone.center_px[1]) < 0.5,
            "{r:?} vs {:?}",
            lone.center_px
        );
        // every peak is in one place or the other
        assert_eq!(peaks.len(), 2 * pairs.len() + rest.len());
        assert_eq!(pair_peaks(&peaks, &p), pairs);
    }

    #[test]
    fn malformed_input_is_an_error_not_a_panic() {
        let p = params(TargetCase::Two);
        let data = vec![0.0f32; 10];
        let v = ChwView {
            width: 4,
            height: 4,
            data: &data,
        };
        assert!(matches!(
            locate_circles(&v, &p),
            Err(CircleError::BadLength { expected: 48, .. })
        ));
        let mut q = p.clone();
        q.pair_distance_px[1] = [5.0, 2.0];
        let data = vec![0.0f32; 48];
        let v = ChwView {
            width: 4,
            height: 4,
            data: &data,
        };
        assert!(matches!(
            locate_circles(&v, &q),
            Err(CircleError::BadDistance { class: 1, .. })
        ));
    }
}
