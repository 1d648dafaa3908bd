//! `SimArm`, the digital twin of the OWI arm: not an echo of the commands but
//! an arm with its own true parameters, drawn from a seed around the nominal
//! config, that the controller never sees. A motor commanded for m ms moves
//! for (m - true lag) at its true, direction-dependent rate, slowed as the
//! battery sags and by per-move noise; a reversal first takes up the true
//! backlash; a joint stalls silently at its true end stop; the gripper
//! grasps an object when its closing fingers straddle it at a feasible
//! angle, carries it, and drops it where it opens.
//!
//! `SimCell` holds the twin and the table (`World`) behind one lock; the
//! simulated device drives it and the simulated camera reads it.

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::arm::grasp::axis_deviation;
use crate::arm::{ArmModel, Joints, MOTORS};
use crate::config::{CellConfig, ObjectClass, Range};
use crate::sim::world::World;

/// The twin's true parameters (what calibration tries to find).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrueParams {
    /// rate per motor and direction: `[+ , -]` (rad/s; gripper cm/s)
    pub rate: [[f64; 2]; MOTORS],
    /// start lag per motor (ms)
    pub lag_ms: [f64; MOTORS],
    /// travel lost on a reversal per motor (rad; gripper cm)
    pub backlash: [f64; MOTORS],
    /// end stops per motor (rad; gripper cm)
    pub stops: [Range; MOTORS],
    /// rate loss when the battery is flat (fraction, e.g. 0.12)
    pub sag_max: f64,
    /// motor-on seconds for the sag to reach 63 % of `sag_max`
    pub sag_tau_s: f64,
    /// standard deviation of the per-move rate factor
    pub rate_noise_sd: f64,
    /// standard deviation of the per-move start lag (ms)
    pub lag_noise_ms: f64,
}

impl TrueParams {
    /// Draw true parameters around the nominal config: rates within +-10 %
    /// per joint and direction, lag within +-20 %, backlash within +-30 %,
    /// end stops 0.5 - 4 deg beyond the configured limits.
    pub fn draw(cfg: &CellConfig, rng: &mut impl Rng) -> Self {
        let m = &cfg.motors;
        let mut rate = [[0.0; 2]; MOTORS];
        let mut lag_ms = [0.0; MOTORS];
        let mut backlash = [0.0; MOTORS];
        let mut stops = [Range { min: 0.0, max: 0.0 }; MOTORS];
        let lag_common = m.start_lag_ms * rng.gen_range(0.85..1.15);
        for i in 0..MOTORS {
            let r = &m.rates[i];
            rate[i] = [
                r.up_per_s * rng.gen_range(0.9..1.1),
                r.down_per_s * rng.gen_range(0.9..1.1),
            ];
            lag_ms[i] = (lag_common * rng.gen_range(0.9..1.1)).max(0.0);
            backlash[i] = r.backlash * rng.gen_range(0.7..1.3);
            stops[i] = if i < 4 {
                let lim = cfg.limits.rotary_rad[i];
                Range {
                    min: lim.min - rng.gen_range(0.5..4.0_f64).to_radians(),
                    max: lim.max + rng.gen_range(0.5..4.0_f64).to_radians(),
                }
            } else {
                let lim = cfg.limits.gripper_cm;
                Range {
                    min: lim.min.max(0.0),
                    max: lim.max + rng.gen_range(0.0..0.2),
                }
            };
        }
        TrueParams {
            rate,
            lag_ms,
            backlash,
            stops,
            sag_max: rng.gen_range(0.08..0.15),
            sag_tau_s: rng.gen_range(900.0..1800.0),
            rate_noise_sd: 0.015,
            lag_noise_ms: 8.0,
        }
    }
}

/// An object in the gripper: its index in the world and where it sits
/// relative to the tip (arm frame: radial, tangential, up; cm) and to the
/// base direction (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Held {
    pub index: usize,
    pub offset_cm: [f64; 3],
    pub angle_rel_rad: f64,
    /// opening at which the fingers stall on it (cm)
    pub width_cm: f64,
}

/// The simulated arm.
#[derive(Debug, Clone)]
pub struct SimArm {
    params: TrueParams,
    model: ArmModel,
    joints: [f64; MOTORS],
    last_dir: [i8; MOTORS],
    /// backlash still to take up before the joint moves (per motor)
    slack: [f64; MOTORS],
    /// this move's rate factor and lag per motor
    move_factor: [f64; MOTORS],
    move_lag_ms: [f64; MOTORS],
    on_time_s: f64,
    moves: u64,
    held: Option<Held>,
    /// gripper opening when the current move began (cm): closing fingers
    /// gather a part that lay between them at that opening
    open_at_move_start: f64,
    /// where the fingers began to close, since the last `take_closes`
    closes: Vec<FingerClose>,
    classes: Vec<ObjectClass>,
    rng: ChaCha8Rng,
}

/// The twin's true fingertips as a close of the gripper began.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FingerClose {
    /// fingertip centre, table frame (cm)
    pub tip_cm: [f64; 3],
    /// the gripper's pitch (rad; straight down is -pi/2)
    pub pitch_rad: f64,
}

/// Standard normal draw (Box-Muller) without another dependency.
fn normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
    let u2: f64 = rng.r#gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}

impl SimArm {
    /// A twin with parameters drawn from `seed`, standing at the config's
    /// home pose (where the operator puts the arm before a session).
    pub fn new(cfg: &CellConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let params = TrueParams::draw(cfg, &mut rng);
        Self::with_params(cfg, params, rng)
    }

    /// A twin with given true parameters (tests, calibration studies).
    pub fn with_params(cfg: &CellConfig, params: TrueParams, rng: ChaCha8Rng) -> Self {
        SimArm {
            model: ArmModel::from_config(cfg),
            joints: cfg.home.to_array(),
            last_dir: [0; MOTORS],
            slack: [0.0; MOTORS],
            move_factor: [1.0; MOTORS],
            move_lag_ms: params.lag_ms,
            on_time_s: 0.0,
            moves: 0,
            held: None,
            open_at_move_start: 0.0,
            closes: Vec::new(),
            classes: cfg.classes.clone(),
            params,
            rng,
        }
    }

    pub fn params(&self) -> &TrueParams {
        &self.params
    }

    /// The true joint values (rad; gripper opening cm).
    pub fn true_joints(&self) -> Joints {
        Joints::from_array(self.joints)
    }

    /// Put the arm somewhere by hand (as an operator would), motors off.
    /// The gears are left with an unknown part of their play still to take
    /// up (up to half the backlash), whichever way the next move goes.
    pub fn set_joints(&mut self, j: Joints) {
        let a = j.to_array();
        for (i, v) in a.iter().enumerate() {
            let s = self.params.stops[i];
            self.joints[i] = v.clamp(s.min, s.max);
            self.last_dir[i] = 0;
            self.slack[i] = self.params.backlash[i] * self.rng.gen_range(0.0..0.5);
        }
    }

    /// The gripper tip in the table frame (cm).
    pub fn tip_table_cm(&self) -> [f64; 3] {
        self.model.fk_table(&self.true_joints()).tip_cm
    }

    /// Where the fingers began to close since the last call (truth, for
    /// scoring only).
    pub fn take_closes(&mut self) -> Vec<FingerClose> {
        std::mem::take(&mut self.closes)
    }

    pub fn held(&self) -> Option<Held> {
        self.held
    }

    /// Motor-on seconds so far (drives the battery sag).
    pub fn on_time_s(&self) -> f64 {
        self.on_time_s
    }

    /// The battery's rate factor now (1 = fresh).
    pub fn battery_factor(&self) -> f64 {
        1.0 - self.params.sag_max * (1.0 - (-self.on_time_s / self.params.sag_tau_s).exp())
    }

    /// A new move starts: draw this move's noise.
    pub fn begin_move(&mut self) {
        self.moves += 1;
        self.open_at_move_start = self.joints[4];
        for i in 0..MOTORS {
            let f = 1.0 + self.params.rate_noise_sd * normal(&mut self.rng);
            self.move_factor[i] = f.clamp(0.9, 1.1);
            let lag = self.params.lag_ms[i] + self.params.lag_noise_ms * normal(&mut self.rng);
            self.move_lag_ms[i] = lag.max(0.0);
        }
    }

    /// Motor `i` ran in direction `dir` (+1 / -1) over the window
    /// `[from_ms, to_ms)` of its on-time in the current move.
    pub fn drive(&mut self, world: &mut World, i: usize, dir: i8, from_ms: f64, to_ms: f64) {
        if i >= MOTORS || dir == 0 || to_ms <= from_ms {
            return;
        }
        self.on_time_s += (to_ms - from_ms) / 1000.0;
        let lag = self.move_lag_ms[i];
        let eff_ms = (to_ms.max(lag) - from_ms.max(lag)).max(0.0);
        if eff_ms <= 0.0 {
            return;
        }
        if self.last_dir[i] != 0 && self.last_dir[i] != dir {
            self.slack[i] = self.params.backlash[i];
        }
        self.last_dir[i] = dir;
        let k = if dir > 0 { 0 } else { 1 };
        let rate = self.params.rate[i][k] * self.battery_factor() * self.move_factor[i];
        let mut travel = rate * eff_ms / 1000.0;
        let take = travel.min(self.slack[i]);
        self.slack[i] -= take;
        travel -= take;
        if travel <= 0.0 {
            return;
        }
        let stops = self.params.stops[i];
        let before = self.joints[i];
        let unclamped = before + f64::from(dir) * travel;
        let mut after = unclamped.clamp(stops.min, stops.max);
        if after != unclamped {
            tracing::trace!(
                joint = i,
                at = after,
                "twin: the joint is at its end stop, it stalls"
            );
        }
        if i == 4 {
            after = self.gripper(world, before, after);
        } else if (1..4).contains(&i) {
            after = self.stop_at_table(i, before, after);
        }
        self.joints[i] = after;
        self.carry(world);
    }

    /// Lowest point of the fingers above the table (cm) with joint `i` at `v`.
    fn tip_z_with(&self, i: usize, v: f64) -> f64 {
        let mut a = self.joints;
        a[i] = v;
        self.model.fk_base(&Joints::from_array(a)).tip_cm[2]
    }

    /// The table is solid: a pitch joint that would push the fingertips
    /// below its surface stalls where they touch it (as the real arm's
    /// clutch slips), silently.
    fn stop_at_table(&self, i: usize, before: f64, after: f64) -> f64 {
        if self.tip_z_with(i, after) >= 0.0 {
            return after;
        }
        tracing::trace!(joint = i, tip = ?self.tip_table_cm(), "twin: the fingertips touch the table, the joint stalls");
        if self.tip_z_with(i, before) < 0.0 {
            // already touching (or started below): do not dig further in
            return before;
        }
        let (mut lo, mut hi) = (before, after);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if self.tip_z_with(i, mid) >= 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }

    /// The gripper moves from `before` to `after` (cm): grasp, stall on a
    /// held part, or release. Returns where it really ends.
    fn gripper(&mut self, world: &mut World, before: f64, after: f64) -> f64 {
        if let Some(h) = self.held {
            if after < h.width_cm {
                return h.width_cm.min(before);
            }
            if after > h.width_cm + 0.1 {
                if let Some(o) = world.objects.get_mut(h.index) {
                    o.held = false;
                    o.z_cm = 0.0;
                }
                self.held = None;
            }
            return after;
        }
        if after >= before {
            return after;
        }
        if before == self.open_at_move_start {
            let j = self.true_joints();
            self.closes.push(FingerClose {
                tip_cm: self.tip_table_cm(),
                pitch_rad: j.pitch_rad(),
            });
        }
        if let Some(h) = self.find_grasp(world, before, after) {
            if let Some(o) = world.objects.get_mut(h.index) {
                o.held = true;
            }
            self.held = Some(h);
            return h.width_cm.min(before);
        }
        // once per close, as it begins
        if before == self.open_at_move_start && tracing::enabled!(tracing::Level::DEBUG) {
            let tip = self.tip_table_cm();
            let base_dir = self.model.table.base_yaw_rad + self.true_joints().base_rad;
            let (sb, cb) = base_dir.sin_cos();
            let nearest = world
                .objects
                .iter()
                .filter(|o| !o.held)
                .map(|o| {
                    let (dx, dy) = (o.x_cm - tip[0], o.y_cm - tip[1]);
                    (dx * cb + dy * sb, -dx * sb + dy * cb, o.z_cm - tip[2])
                })
                .min_by(|a, b| a.0.hypot(a.1).total_cmp(&b.0.hypot(b.1)));
            tracing::debug!(
                ?tip,
                pitch_deg = self.true_joints().pitch_rad().to_degrees(),
                opening = self.open_at_move_start.max(before),
                ?nearest,
                "twin: the fingers close (nearest part: radial, tangential, height off the tip, cm)"
            );
        }
        after
    }

    /// Which object, if any, the fingers close on between openings
    /// `before` and `after`: the tip must be low enough, pointing down, the
    /// part between the fingers, and its width across the fingers (which
    /// grows with its deviation from radial) inside the opening.
    fn find_grasp(&self, world: &World, before: f64, after: f64) -> Option<Held> {
        let j = self.true_joints();
        let tip = self.tip_table_cm();
        let pitch = j.pitch_rad();
        if !(-140f64.to_radians()..=-40f64.to_radians()).contains(&pitch) {
            return None;
        }
        let base_dir = self.model.table.base_yaw_rad + j.base_rad;
        let (sb, cb) = base_dir.sin_cos();
        for (index, o) in world.objects.iter().enumerate() {
            if o.held {
                continue;
            }
            let Some(class) = self.class_dims(o.class) else {
                continue;
            };
            let (length, width, height, symmetry) = class;
            if tip[2] < o.z_cm - 0.3 || tip[2] > o.z_cm + height {
                continue;
            }
            let dev = axis_deviation(o.angle_rad, base_dir, symmetry);
            let across = width * dev.cos() + length * dev.sin();
            let along = length * dev.cos() + width * dev.sin();
            if across > before || across < after {
                continue;
            }
            let dx = o.x_cm - tip[0];
            let dy = o.y_cm - tip[1];
            let d_r = dx * cb + dy * sb;
            let d_t = -dx * sb + dy * cb;
            // the part must lie between the fingers as they were when this
            // close began; the closing fingers then centre it
            let opening = self.open_at_move_start.max(before);
            if d_t.abs() + across / 2.0 > opening / 2.0 + 0.1 {
                continue;
            }
            if d_r.abs() > (along / 2.0 - 0.2).max(0.2) {
                continue;
            }
            // The closing fingers centre the part between them.
            return Some(Held {
                index,
                offset_cm: [d_r, 0.0, o.z_cm - tip[2]],
                angle_rel_rad: o.angle_rad - base_dir,
                width_cm: across,
            });
        }
        None
    }

    fn class_dims(&self, class: usize) -> Option<(f64, f64, f64, f64)> {
        self.classes
            .get(class)
            .map(|c| (c.length_cm, c.width_cm, c.height_cm, c.symmetry_rad))
    }

    /// A held part follows the tip.
    fn carry(&self, world: &mut World) {
        let Some(h) = self.held else { return };
        let j = self.true_joints();
        let tip = self.tip_table_cm();
        let base_dir = self.model.table.base_yaw_rad + j.base_rad;
        let (sb, cb) = base_dir.sin_cos();
        if let Some(o) = world.objects.get_mut(h.index) {
            o.x_cm = tip[0] + h.offset_cm[0] * cb - h.offset_cm[1] * sb;
            o.y_cm = tip[1] + h.offset_cm[0] * sb + h.offset_cm[1] * cb;
            o.z_cm = (tip[2] + h.offset_cm[2]).max(0.0);
            o.angle_rad = crate::arm::kinematics::wrap_pi(base_dir + h.angle_rel_rad);
        }
    }
}

/// The twin and its table behind one lock: the simulated device drives it,
/// the simulated camera and tests read it.
#[derive(Debug, Clone)]
pub struct SimCell {
    pub arm: SimArm,
    pub world: World,
}

impl SimCell {
    pub fn new(arm: SimArm, world: World) -> Self {
        SimCell { arm, world }
    }

    /// The arm's true joints (for the camera renderer).
    pub fn true_joints(&self) -> Joints {
        self.arm.true_joints()
    }
}
