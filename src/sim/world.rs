//! The simulated table: objects of the config's classes lying at true poses.
//! The simulated arm moves them (grasp, carry, release) and the simulated
//! camera renders them; the controller never reads this directly.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::config::CellConfig;

/// One object on (or held above) the table. Poses are in the table frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldObject {
    /// index into `CellConfig::classes`
    pub class: usize,
    /// centre (cm, table frame)
    pub x_cm: f64,
    pub y_cm: f64,
    /// height of the object's bottom above the table (cm); 0 when lying on it
    pub z_cm: f64,
    /// direction of the long axis (rad, CCW from table +x)
    pub angle_rad: f64,
    /// true while the gripper holds it
    pub held: bool,
}

/// The table with its objects.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct World {
    pub objects: Vec<WorldObject>,
}

/// Options for scattering objects.
#[derive(Debug, Clone, PartialEq)]
pub struct ScatterOptions {
    /// how many objects
    pub count: usize,
    /// which classes may appear (indices into the config's classes); empty = all
    pub classes: Vec<usize>,
    /// keep this far from the workspace edge (cm)
    pub margin_cm: f64,
    /// minimum centre distance between two objects, beyond their footprints (cm)
    pub gap_cm: f64,
    /// keep this far from the place spot (cm)
    pub place_clear_cm: f64,
    /// lay each object with its long axis within this angle of the arm's
    /// radial direction (rad), as an operator or a feeder would for an arm
    /// without wrist roll; None: any orientation
    pub radial_spread_rad: Option<f64>,
    /// per class (config index): lay it no further than this from radial
    /// (rad), tighter than `radial_spread_rad` where given
    pub class_spread_rad: Vec<f64>,
}

impl Default for ScatterOptions {
    fn default() -> Self {
        ScatterOptions {
            count: 4,
            classes: Vec::new(),
            margin_cm: 2.5,
            gap_cm: 0.5,
            place_clear_cm: 5.0,
            radial_spread_rad: None,
            class_spread_rad: Vec::new(),
        }
    }
}

impl World {
    /// Objects away from the place spot (beyond the config's place zone),
    /// held ones included: what the operator reckons is left to pick.
    pub fn away_from_place(&self, cfg: &CellConfig) -> usize {
        let [px, py] = cfg.place_cm;
        self.objects
            .iter()
            .filter(|o| (o.x_cm - px).hypot(o.y_cm - py) > cfg.cycle.place_zone_cm)
            .count()
    }

    /// Objects lying at the place spot (within the place zone, not held).
    pub fn at_place(&self, cfg: &CellConfig) -> usize {
        let [px, py] = cfg.place_cm;
        self.objects
            .iter()
            .filter(|o| !o.held && (o.x_cm - px).hypot(o.y_cm - py) <= cfg.cycle.place_zone_cm)
            .count()
    }

    /// The operator empties the bin: every object in the place zone goes,
    /// but one the gripper holds.
    pub fn empty_place_spot(&mut self, cfg: &CellConfig) {
        let [px, py] = cfg.place_cm;
        let zone = cfg.cycle.place_zone_cm;
        self.objects
            .retain(|o| o.held || (o.x_cm - px).hypot(o.y_cm - py) > zone);
    }

    /// Scatter objects at random, non-overlapping poses inside the workspace.
    /// Gives up on an object after many tries (a crowded table), so the result
    /// may hold fewer than `count`.
    pub fn scatter<R: Rng>(cfg: &CellConfig, opts: &ScatterOptions, rng: &mut R) -> World {
        let ws = &cfg.workspace;
        let classes: Vec<usize> = if opts.classes.is_empty() {
            (0..cfg.classes.len()).collect()
        } else {
            opts.classes
                .iter()
                .copied()
                .filter(|&c| c < cfg.classes.len())
                .collect()
        };
        let mut w = World::default();
        if classes.is_empty() {
            return w;
        }
        for _ in 0..opts.count {
            let class = classes[rng.gen_range(0..classes.len())];
            let half = cfg.classes[class].length_cm / 2.0;
            for _try in 0..200 {
                let m = opts.margin_cm.max(half);
                if ws.x_cm.max - ws.x_cm.min <= 2.0 * m || ws.y_cm.max - ws.y_cm.min <= 2.0 * m {
                    break;
                }
                let x = rng.gen_range(ws.x_cm.min + m..ws.x_cm.max - m);
                let y = rng.gen_range(ws.y_cm.min + m..ws.y_cm.max - m);
                let spread =
                    opts.radial_spread_rad
                        .map(|s| match opts.class_spread_rad.get(class) {
                            Some(&c) => s.min(c.max(0.0)),
                            None => s,
                        });
                let angle = match spread {
                    Some(s) if s > 0.0 => {
                        let radial = (y - cfg.table.base_y_cm).atan2(x - cfg.table.base_x_cm);
                        let flip = if rng.gen_bool(0.5) {
                            std::f64::consts::PI
                        } else {
                            0.0
                        };
                        radial + flip + rng.gen_range(-s..s)
                    }
                    Some(_) => (y - cfg.table.base_y_cm).atan2(x - cfg.table.base_x_cm),
                    None => rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI),
                };
                let clear_of_others = w.objects.iter().all(|o| {
                    let r = cfg.classes[o.class].length_cm / 2.0 + half + opts.gap_cm;
                    (o.x_cm - x).hypot(o.y_cm - y) > r
                });
                let clear_of_place =
                    (cfg.place_cm[0] - x).hypot(cfg.place_cm[1] - y) > opts.place_clear_cm + half;
                let clear_of_keepout = ws.keepout.iter().all(|k| {
                    !(x + half > k.x_cm.min
                        && x - half < k.x_cm.max
                        && y + half > k.y_cm.min
                        && y - half < k.y_cm.max)
                });
                if clear_of_others && clear_of_place && clear_of_keepout {
                    w.objects.push(WorldObject {
                        class,
                        x_cm: x,
                        y_cm: y,
                        z_cm: 0.0,
                        angle_rad: angle,
                        held: false,
                    });
                    break;
                }
            }
        }
        w
    }
}
