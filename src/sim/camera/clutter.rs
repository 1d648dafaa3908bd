//! Things on the table that are not parts: coins, paper scraps, tape,
//! screws and cables, as a real bench has them. They are flat (a few
//! tenths of a millimetre to a few millimetres high, drawn on the table's
//! surface, under the parts), so the arm never meets them; the camera
//! sees them, and so do the localizers, which must not take them for parts.
//! No colour of theirs is near the arm's markers' (the cell file's
//! `[marker]`), as an integrator would keep the bench.

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{CellConfig, MARKER_CHROMA_APART};
use crate::domain::chroma_distance;

/// What a piece of clutter is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClutterKind {
    /// a disc with a darker rim
    Coin,
    /// a rectangle of paper (a scrap, a sticky note)
    Paper,
    /// a strip of tape
    Tape,
    /// a short dark bar with a head
    Screw,
    /// a long thin strip
    Cable,
}

/// One piece of clutter on the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clutter {
    pub kind: ClutterKind,
    /// centre (table cm)
    pub x_cm: f64,
    pub y_cm: f64,
    /// direction of its long side (rad, CCW from table +x)
    pub angle_rad: f64,
    /// half its length and half its width (cm); a coin's radius twice
    pub half_cm: [f64; 2],
    /// RGB 0..1, unlit
    pub colour: [f32; 3],
}

impl Clutter {
    /// Its colour at a table point, if it covers it.
    pub fn colour_at(&self, x: f64, y: f64) -> Option<[f32; 3]> {
        let (dx, dy) = (x - self.x_cm, y - self.y_cm);
        // the renderer asks this of every table pixel: most are far away,
        // told by a circle round the piece (a screw's head reaches 2 widths
        // past its end) before any trigonometry
        let [hl, hw] = self.half_cm;
        let reach = hl + 2.0 * hw;
        if dx * dx + dy * dy > reach * reach {
            return None;
        }
        let (s, c) = self.angle_rad.sin_cos();
        let (u, v) = (dx * c + dy * s, -dx * s + dy * c);
        let shade = |k: f32| self.colour.map(|ch| (ch * k).min(1.0));
        match self.kind {
            ClutterKind::Coin => {
                let r = u.hypot(v);
                if r > hl {
                    return None;
                }
                // a darker rim, a lighter relief in the middle
                Some(if r > 0.85 * hl {
                    shade(0.7)
                } else if r < 0.4 * hl {
                    shade(1.1)
                } else {
                    self.colour
                })
            }
            ClutterKind::Screw => {
                // the head: a disc at one end
                let head = (u - hl).hypot(v) <= 1.8 * hw;
                let shank = u.abs() <= hl && v.abs() <= hw;
                if !(head || shank) {
                    return None;
                }
                // thread: bright and dark bands along the shank
                let band = ((u * 12.0).sin() > 0.0) as u8 as f32;
                Some(if head {
                    shade(1.2)
                } else {
                    shade(0.8 + 0.3 * band)
                })
            }
            ClutterKind::Paper | ClutterKind::Tape | ClutterKind::Cable => {
                if u.abs() > hl || v.abs() > hw {
                    return None;
                }
                // a cable's round top is lighter along its middle
                Some(match self.kind {
                    ClutterKind::Cable => shade(1.0 + 0.5 * (1.0 - (v / hw).abs()) as f32),
                    _ => self.colour,
                })
            }
        }
    }
}

/// The colours each kind comes in (RGB 0..1).
fn palette(kind: ClutterKind) -> &'static [[f32; 3]] {
    match kind {
        ClutterKind::Coin => &[[0.72, 0.72, 0.70], [0.72, 0.46, 0.30], [0.80, 0.68, 0.35]],
        ClutterKind::Paper => &[[0.93, 0.93, 0.90], [0.96, 0.90, 0.45], [0.85, 0.88, 0.95]],
        ClutterKind::Tape => &[[0.86, 0.79, 0.60], [0.55, 0.55, 0.56], [0.20, 0.32, 0.72]],
        ClutterKind::Screw => &[[0.40, 0.40, 0.42], [0.62, 0.60, 0.55]],
        ClutterKind::Cable => &[[0.07, 0.07, 0.08], [0.88, 0.88, 0.86], [0.75, 0.12, 0.10]],
    }
}

/// `count` pieces of clutter scattered over the cell's workspace (seeded),
/// of every kind in turn, each in a colour away from the markers'.
pub fn scatter_clutter(cfg: &CellConfig, count: usize, seed: u64) -> Vec<Clutter> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xC1u64.rotate_left(40));
    let ws = &cfg.workspace;
    let kinds = [
        ClutterKind::Coin,
        ClutterKind::Paper,
        ClutterKind::Tape,
        ClutterKind::Screw,
        ClutterKind::Cable,
    ];
    let markers: Vec<[u8; 3]> = std::iter::once(cfg.marker.colour)
        .chain(cfg.marker.finger.map(|f| f.colour))
        .collect();
    let far_from_markers = |c: &[f32; 3]| {
        let c8 = c.map(|v| (v * 255.0).round().clamp(0.0, 255.0) as u8);
        markers
            .iter()
            .all(|m| chroma_distance(*m, c8) >= MARKER_CHROMA_APART)
    };
    (0..count)
        .map(|k| {
            let kind = kinds[k % kinds.len()];
            let half_cm = match kind {
                ClutterKind::Coin => {
                    let r = rng.gen_range(0.9..1.25);
                    [r, r]
                }
                ClutterKind::Paper => [rng.gen_range(1.0..2.5), rng.gen_range(0.75..2.0)],
                ClutterKind::Tape => [rng.gen_range(2.0..4.0), rng.gen_range(0.45..0.6)],
                ClutterKind::Screw => [rng.gen_range(0.7..1.2), rng.gen_range(0.12..0.18)],
                ClutterKind::Cable => [rng.gen_range(6.0..10.0), rng.gen_range(0.15..0.25)],
            };
            let colours: Vec<[f32; 3]> = palette(kind)
                .iter()
                .copied()
                .filter(|c| far_from_markers(c))
                .collect();
            let colour = if colours.is_empty() {
                [0.5, 0.5, 0.5]
            } else {
                colours[rng.gen_range(0..colours.len())]
            };
            Clutter {
                kind,
                x_cm: rng.gen_range(ws.x_cm.min..ws.x_cm.max),
                y_cm: rng.gen_range(ws.y_cm.min..ws.y_cm.max),
                angle_rad: rng.gen_range(0.0..PI),
                half_cm,
                colour,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clutter_is_seeded_on_the_table_and_away_from_the_markers_colours() {
        let cfg = CellConfig::default_cell().unwrap();
        let a = scatter_clutter(&cfg, 12, 5);
        assert_eq!(
            a,
            scatter_clutter(&cfg, 12, 5),
            "the same seed, the same bench"
        );
        assert_ne!(a, scatter_clutter(&cfg, 12, 6));
        assert!(scatter_clutter(&cfg, 0, 5).is_empty());
        let ws = &cfg.workspace;
        for c in &a {
            assert!(
                ws.x_cm.contains(c.x_cm) && ws.y_cm.contains(c.y_cm),
                "{c:?}"
            );
            let c8 = c.colour.map(|v| (v * 255.0).round() as u8);
            assert!(chroma_distance(cfg.marker.colour, c8) >= MARKER_CHROMA_APART);
            // it covers its own centre and nothing 20 cm away
            assert!(c.colour_at(c.x_cm, c.y_cm).is_some(), "{c:?}");
            assert!(c.colour_at(c.x_cm + 20.0, c.y_cm).is_none());
        }
        // every kind appears in twelve
        for k in [ClutterKind::Coin, ClutterKind::Cable, ClutterKind::Screw] {
            assert!(a.iter().any(|c| c.kind == k));
        }
    }

    #[test]
    fn a_strip_covers_its_length_not_its_side() {
        let t = Clutter {
            kind: ClutterKind::Tape,
            x_cm: 10.0,
            y_cm: 5.0,
            angle_rad: PI / 2.0,
            half_cm: [3.0, 0.5],
            colour: [0.2, 0.3, 0.7],
        };
        // long side along +y
        assert!(t.colour_at(10.0, 7.5).is_some());
        assert!(t.colour_at(12.0, 5.0).is_none());
        assert_eq!(t.colour_at(10.2, 5.0), Some([0.2, 0.3, 0.7]));
    }
}
