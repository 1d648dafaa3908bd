//! The gripper marker seen from above: the arm has no encoders, so the only
//! way to know where the tip really is, is to look. A painted ball on the
//! gripper's back (docs/marker.md) shows as a blob of one saturated colour;
//! this finds it near where dead reckoning says it should be.
//!
//! Pure: works on a packed BGR buffer. Pixel coordinates follow OpenCV: the
//! centre of pixel (u, v) is at (u, v).

use serde::Serialize;

use crate::domain::chroma;
pub use crate::domain::chroma_distance;

/// The scatter of a ball's seen centre about where the model puts it (px,
/// sd): the blob's centroid (a sphere's image is centred a little off its
/// centre's projection, and the arm can cut it), and the lens model above
/// the table.
pub const SIGHT_SD_PX: f64 = 1.0;

/// A ball showing less than this share of its expected area is not
/// measured: too much of it is hidden for its centroid to say where it is.
pub const MIN_VISIBLE: f64 = 0.5;

/// The scatter (px, sd) of a ball's seen centre, from the blob's area and
/// the radius (px) the ball should show at: [`SIGHT_SD_PX`] for a whole
/// ball, more for one the arm partly hides (a disc cut to a share q of its
/// area has its centroid moved by up to some 0.8 (1 - q) of its radius);
/// `None` below [`MIN_VISIBLE`].
pub fn sight_sd_px(area_px: usize, r_px: f64) -> Option<f64> {
    if !(r_px.is_finite() && r_px > 0.0) {
        return None;
    }
    let q = area_px as f64 / (std::f64::consts::PI * r_px * r_px);
    if q < MIN_VISIBLE {
        return None;
    }
    let hidden = (1.0 - q).clamp(0.0, 1.0);
    Some(SIGHT_SD_PX.hypot(0.8 * r_px * hidden))
}

/// A blob of the marker's colour.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MarkerBlob {
    /// centroid (px)
    pub center_px: [f64; 2],
    /// pixels in the blob
    pub area_px: usize,
    /// the farthest pixel's distance from the centroid (px): about
    /// `sqrt(area / pi)` for a whole disc, more for one cut by something in
    /// front of it
    pub reach_px: f64,
}

impl MarkerBlob {
    /// Whether the blob is a whole disc (or the slight ellipse of a ball
    /// off the optical axis), not one partly hidden: its farthest pixel is
    /// within 8 % and a pixel of the radius its area gives.
    pub fn is_whole(&self) -> bool {
        let r = (self.area_px as f64 / std::f64::consts::PI).sqrt();
        self.reach_px <= 1.08 * r + 1.0
    }
}

/// What to look for, and where.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerSearch {
    /// the ball's colour (RGB)
    pub colour: [u8; 3],
    /// centre of the search window (px)
    pub near_px: [f64; 2],
    /// half size of the square search window (px)
    pub search_px: f64,
    /// fewest pixels a blob must have to count
    pub min_area_px: usize,
}

/// Whether a pixel has the marker's colour: the same chromaticity (so shade
/// and lighting changes do not matter), bright and saturated enough not to
/// be sensor noise on a dark or grey surface.
fn matches(px: &[u8], target: [f64; 3]) -> bool {
    let (b, g, r) = (px[0] as f64, px[1] as f64, px[2] as f64);
    let hi = r.max(g).max(b);
    let lo = r.min(g).min(b);
    if r + g + b < 60.0 || hi - lo < 40.0 {
        return false;
    }
    match chroma(r, g, b) {
        Some(c) => {
            (c[0] - target[0]).abs() + (c[1] - target[1]).abs() + (c[2] - target[2]).abs() < 0.15
        }
        None => false,
    }
}

/// The largest blob of the marker's colour in the search window, if it has
/// at least `min_area_px` pixels. `bgr` is `width * height * 3` bytes; a
/// shorter buffer or an empty window finds nothing.
pub fn find_marker(
    bgr: &[u8],
    width: usize,
    height: usize,
    s: &MarkerSearch,
) -> Option<MarkerBlob> {
    if width == 0 || height == 0 || bgr.len() < width * height * 3 {
        return None;
    }
    let [r, g, b] = s.colour.map(f64::from);
    let target = chroma(r, g, b)?;
    if !(s.near_px[0].is_finite() && s.near_px[1].is_finite() && s.search_px.is_finite()) {
        return None;
    }
    let lo = |c: f64, n: usize| (c - s.search_px).floor().clamp(0.0, n as f64) as usize;
    let hi = |c: f64, n: usize| ((c + s.search_px).ceil() + 1.0).clamp(0.0, n as f64) as usize;
    let (u0, u1) = (lo(s.near_px[0], width), hi(s.near_px[0], width));
    let (v0, v1) = (lo(s.near_px[1], height), hi(s.near_px[1], height));
    if u0 >= u1 || v0 >= v1 {
        return None;
    }
    let (ww, wh) = (u1 - u0, v1 - v0);
    let mut mask = vec![false; ww * wh];
    for v in v0..v1 {
        for u in u0..u1 {
            let i = (v * width + u) * 3;
            mask[(v - v0) * ww + (u - u0)] = matches(&bgr[i..i + 3], target);
        }
    }
    // connected components (4-neighbours), the largest wins
    let mut seen = vec![false; ww * wh];
    let mut best: Option<MarkerBlob> = None;
    let mut stack = Vec::new();
    let mut members = Vec::new();
    for start in 0..ww * wh {
        if !mask[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let (mut n, mut su, mut sv) = (0usize, 0.0f64, 0.0f64);
        members.clear();
        while let Some(i) = stack.pop() {
            let (x, y) = (i % ww, i / ww);
            members.push(i);
            n += 1;
            su += (x + u0) as f64;
            sv += (y + v0) as f64;
            let mut visit = |j: usize| {
                if mask[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < ww {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - ww);
            }
            if y + 1 < wh {
                visit(i + ww);
            }
        }
        if best.is_none_or(|b| n > b.area_px) {
            let c = [su / n as f64, sv / n as f64];
            let reach = members
                .iter()
                .map(|&i| ((i % ww + u0) as f64 - c[0]).hypot((i / ww + v0) as f64 - c[1]))
                .fold(0.0, f64::max);
            best = Some(MarkerBlob {
                center_px: c,
                area_px: n,
                reach_px: reach,
            });
        }
    }
    best.filter(|b| b.area_px >= s.min_area_px.max(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAGENTA: [u8; 3] = [225, 40, 200];

    /// A grey-green textured background with a shaded disc of `colour`.
    fn scene(w: usize, h: usize, disc: Option<([f64; 2], f64, [u8; 3])>) -> Vec<u8> {
        let mut img = vec![0u8; w * h * 3];
        for v in 0..h {
            for u in 0..w {
                let i = (v * w + u) * 3;
                let t = ((u * 7 + v * 13) % 40) as u8;
                img[i] = 60 + t;
                img[i + 1] = 90 + t;
                img[i + 2] = 70 + t;
                if let Some((c, r, col)) = disc {
                    let d = (u as f64 - c[0]).hypot(v as f64 - c[1]);
                    if d <= r {
                        // shaded: darker towards one side, like a lit ball
                        let k = 0.55 + 0.45 * ((u as f64 - c[0]) / r + 1.0) / 2.0;
                        img[i] = (col[2] as f64 * k) as u8;
                        img[i + 1] = (col[1] as f64 * k) as u8;
                        img[i + 2] = (col[0] as f64 * k) as u8;
                    }
                }
            }
        }
        img
    }

    fn search(near: [f64; 2]) -> MarkerSearch {
        MarkerSearch {
            colour: MAGENTA,
            near_px: near,
            search_px: 40.0,
            min_area_px: 20,
        }
    }

    #[test]
    fn finds_a_shaded_disc_at_its_centre() {
        let c = [101.3, 77.6];
        let img = scene(200, 150, Some((c, 9.0, MAGENTA)));
        let b = find_marker(&img, 200, 150, &search([110.0, 70.0])).expect("found");
        assert!((b.center_px[0] - c[0]).abs() < 0.3, "{:?}", b);
        assert!((b.center_px[1] - c[1]).abs() < 0.3, "{:?}", b);
        let area = std::f64::consts::PI * 81.0;
        assert!((b.area_px as f64 - area).abs() < 0.1 * area, "{:?}", b);
    }

    #[test]
    fn nothing_on_a_scene_without_the_marker() {
        let img = scene(200, 150, None);
        assert_eq!(find_marker(&img, 200, 150, &search([100.0, 75.0])), None);
    }

    #[test]
    fn a_disc_cut_by_an_edge_is_not_whole() {
        let mut img = scene(200, 150, Some(([110.0, 70.0], 20.0, [225, 40, 200])));
        let b = find_marker(&img, 200, 150, &search([110.0, 70.0])).expect("found");
        assert!(b.is_whole(), "{b:?}");
        // grey out the disc's left third, as a finger in front of it would
        for v in 0..150 {
            for u in 0..104 {
                let i = (v * 200 + u) * 3;
                img[i..i + 3].copy_from_slice(&[90, 90, 90]);
            }
        }
        let cut = find_marker(&img, 200, 150, &search([110.0, 70.0])).expect("found");
        assert!(!cut.is_whole(), "{cut:?}");
    }

    #[test]
    fn another_colour_is_not_the_marker() {
        let img = scene(200, 150, Some(([100.0, 75.0], 9.0, [255, 128, 0])));
        assert_eq!(find_marker(&img, 200, 150, &search([100.0, 75.0])), None);
    }

    #[test]
    fn a_marker_outside_the_window_is_not_found() {
        let img = scene(200, 150, Some(([30.0, 30.0], 9.0, MAGENTA)));
        assert_eq!(find_marker(&img, 200, 150, &search([150.0, 110.0])), None);
        assert!(find_marker(&img, 200, 150, &search([50.0, 50.0])).is_some());
    }

    #[test]
    fn a_blob_smaller_than_the_minimum_is_dropped() {
        let img = scene(200, 150, Some(([100.0, 75.0], 2.0, MAGENTA)));
        assert_eq!(find_marker(&img, 200, 150, &search([100.0, 75.0])), None);
    }

    #[test]
    fn a_partly_hidden_ball_is_measured_with_more_scatter_and_a_half_hidden_one_not_at_all() {
        let r = 10.0;
        let whole = std::f64::consts::PI * r * r;
        assert_eq!(sight_sd_px(whole as usize + 1, r), Some(SIGHT_SD_PX));
        let part = sight_sd_px((0.7 * whole) as usize, r).unwrap();
        assert!(part > 2.0 && part < 3.0, "{part}");
        assert_eq!(sight_sd_px((0.4 * whole) as usize, r), None);
        assert_eq!(sight_sd_px(100, f64::NAN), None);
        assert_eq!(sight_sd_px(100, 0.0), None);
    }

    #[test]
    fn bad_input_finds_nothing_instead_of_panicking() {
        let img = scene(20, 10, Some(([5.0, 5.0], 3.0, MAGENTA)));
        assert_eq!(find_marker(&img[..100], 20, 10, &search([5.0, 5.0])), None);
        assert_eq!(find_marker(&img, 0, 10, &search([5.0, 5.0])), None);
        assert_eq!(find_marker(&img, 20, 10, &search([f64::NAN, 5.0])), None);
        assert_eq!(find_marker(&img, 20, 10, &search([-500.0, 5.0])), None);
        let grey = MarkerSearch {
            colour: [0, 0, 0],
            ..search([5.0, 5.0])
        };
        assert_eq!(find_marker(&img, 20, 10, &grey), None);
    }
}
