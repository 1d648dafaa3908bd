//! The motor timing model: the OWI arm has no encoders, so a joint move is a
//! motor on-time. Going from the dead-reckoned joint state to a target takes
//!
//!   ms = start lag(motor) + angle change / rate(motor, direction)
//!        (+ backlash / rate when the joint reverses direction)
//!
//! per motor. Moves longer than the device's max are split (or refused), and
//! a [`JointTracker`] turns the ms the device reports it actually ran back
//! into a dead-reckoned joint state. The same formulas plan and track, so a
//! move planned and run to completion lands the tracker on its target.

use serde::Serialize;

use super::{Joints, MOTORS};
use crate::domain::{JointLimits, MotorModelConfig};

/// Below this change a joint is not moved (rad for joints, cm for the gripper).
const DEADBAND: [f64; MOTORS] = [
    0.05 * std::f64::consts::PI / 180.0,
    0.05 * std::f64::consts::PI / 180.0,
    0.05 * std::f64::consts::PI / 180.0,
    0.05 * std::f64::consts::PI / 180.0,
    0.01,
];

/// Motor names, protocol order.
pub const MOTOR_NAMES: [&str; MOTORS] = crate::domain::MOTOR_NAMES;

/// Signed ms per motor, as in a `MOVE` request.
pub type MotorCommand = [i32; MOTORS];

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error("{motor} move needs {ms} ms, more than the {max_ms} ms limit (splitting is off)")]
    TooLong {
        motor: &'static str,
        ms: u64,
        max_ms: u32,
    },
    #[error("{motor} target {target:.2} is outside its limits [{min:.2}, {max:.2}]")]
    OutOfLimits {
        motor: &'static str,
        target: f64,
        min: f64,
        max: f64,
    },
    #[error("{motor} target is not a finite number")]
    NotFinite { motor: &'static str },
}

/// How the joints of one motion are scheduled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
pub enum PlanMode {
    /// all motors run at once in one MOVE (split only when too long)
    #[default]
    Concurrent,
    /// one motor per MOVE, in motor order: the baseline to compare against
    Sequential,
}

/// Dead-reckoned state: joint values and the direction each motor last ran
/// (-1, 0 = unknown, +1), needed for backlash.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct JointState {
    pub joints: Joints,
    pub last_dir: [i8; MOTORS],
}

impl JointState {
    /// A state with no direction history (backlash is assumed taken up).
    pub fn at(joints: Joints) -> Self {
        JointState {
            joints,
            last_dir: [0; MOTORS],
        }
    }
}

/// A planned motion: the MOVE commands in order and where the model expects
/// the arm to end.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotionPlan {
    pub moves: Vec<MotorCommand>,
    pub expected: JointState,
}

impl MotionPlan {
    /// Sum over moves of the longest motor time: the wall time of the plan (ms).
    pub fn duration_ms(&self) -> u64 {
        self.moves
            .iter()
            .map(|m| m.iter().map(|v| v.unsigned_abs() as u64).max().unwrap_or(0))
            .sum()
    }
}

/// The nominal (or calibrated) motor model of one arm.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorModel {
    pub cfg: MotorModelConfig,
    pub limits: JointLimits,
}

impl MotorModel {
    pub fn new(cfg: MotorModelConfig, limits: JointLimits) -> Self {
        MotorModel { cfg, limits }
    }

    /// The same model with every motor's rates multiplied by `k` (a battery
    /// that sags slows all motors alike); lags and backlash unchanged.
    pub fn scaled(&self, k: f64) -> MotorModel {
        let mut m = self.clone();
        for r in m.cfg.rates.iter_mut() {
            r.up_per_s *= k;
            r.down_per_s *= k;
        }
        m
    }

    fn limit(&self, i: usize) -> crate::domain::Range {
        if i < 4 {
            self.limits.rotary_rad[i]
        } else {
            self.limits.gripper_cm
        }
    }

    /// Rate of motor `i` running `dir` (+1 / -1; rad/s, gripper cm/s).
    pub fn rate(&self, i: usize, dir: i8) -> f64 {
        let r = &self.cfg.rates[i];
        if dir > 0 { r.up_per_s } else { r.down_per_s }
    }

    /// On-time (ms, without start lag) a motor needs to travel `delta`.
    fn travel_ms(&self, i: usize, delta: f64, last_dir: i8) -> (i8, f64) {
        let dir: i8 = if delta > 0.0 { 1 } else { -1 };
        let rate = self.rate(i, dir);
        let mut ms = delta.abs() / rate * 1000.0;
        if last_dir != 0 && last_dir != dir {
            ms += self.cfg.rates[i].backlash / rate * 1000.0;
        }
        (dir, ms)
    }

    /// Plan the motion from `from` to `to`. Targets outside the joint limits
    /// are refused before any command is built.
    pub fn plan(
        &self,
        from: &JointState,
        to: &Joints,
        mode: PlanMode,
    ) -> Result<MotionPlan, MotionError> {
        let target = to.to_array();
        let start = from.joints.to_array();
        // per motor: list of signed chunk ms
        let mut chunks: Vec<Vec<i32>> = vec![Vec::new(); MOTORS];
        let max = self.cfg.max_move_ms as f64;
        for i in 0..MOTORS {
            let lag = self.cfg.rates[i].lag_ms;
            if !target[i].is_finite() {
                return Err(MotionError::NotFinite {
                    motor: MOTOR_NAMES[i],
                });
            }
            let lim = self.limit(i);
            if target[i] < lim.min - 1e-9 || target[i] > lim.max + 1e-9 {
                return Err(MotionError::OutOfLimits {
                    motor: MOTOR_NAMES[i],
                    target: if i < 4 {
                        target[i].to_degrees()
                    } else {
                        target[i]
                    },
                    min: if i < 4 { lim.min.to_degrees() } else { lim.min },
                    max: if i < 4 { lim.max.to_degrees() } else { lim.max },
                });
            }
            let delta = target[i] - start[i];
            if delta.abs() < DEADBAND[i] {
                continue;
            }
            let (dir, travel) = self.travel_ms(i, delta, from.last_dir[i]);
            let total = lag + travel;
            let n = if total <= max {
                1
            } else if self.cfg.split_long_moves {
                (travel / (max - lag)).ceil().max(1.0) as usize
            } else {
                return Err(MotionError::TooLong {
                    motor: MOTOR_NAMES[i],
                    ms: total.round() as u64,
                    max_ms: self.cfg.max_move_ms,
                });
            };
            // Split the travel evenly; each chunk pays the start lag again.
            // Chunks are rounded so that their sum matches the total travel.
            let mut done = 0.0_f64;
            for k in 1..=n {
                let upto = (travel * k as f64 / n as f64).round();
                let piece = upto - done.round();
                done = upto;
                let ms = ((lag + piece).round() as i32).min(self.cfg.max_move_ms as i32);
                chunks[i].push(dir as i32 * ms);
            }
        }
        let mut moves = Vec::new();
        match mode {
            PlanMode::Concurrent => {
                let n = chunks.iter().map(|c| c.len()).max().unwrap_or(0);
                for k in 0..n {
                    let mut m = [0; MOTORS];
                    for i in 0..MOTORS {
                        if let Some(&v) = chunks[i].get(k) {
                            m[i] = v;
                        }
                    }
                    moves.push(m);
                }
            }
            PlanMode::Sequential => {
                for (i, c) in chunks.iter().enumerate() {
                    for &v in c {
                        let mut m = [0; MOTORS];
                        m[i] = v;
                        moves.push(m);
                    }
                }
            }
        }
        let tracker = JointTracker::new(self.clone());
        let mut expected = *from;
        for m in &moves {
            expected = tracker.apply(&expected, m);
        }
        // Rounding to whole ms leaves sub-deadband residue; report the target.
        for i in 0..MOTORS {
            if chunks[i].is_empty() {
                continue;
            }
            let mut a = expected.joints.to_array();
            if (a[i] - target[i]).abs() < DEADBAND[i] {
                a[i] = target[i];
                expected.joints = Joints::from_array(a);
            }
        }
        Ok(MotionPlan { moves, expected })
    }
}

impl MotorModel {
    /// The least time (ms) the motors could take from `from` to `to`, all
    /// running at once: for each motor that must move, its start lag and its
    /// travel at its rate; the slowest motor's. Backlash, splits at
    /// `max_move_ms` and the paths that keep the tip off the table are left
    /// out, so a real move takes at least this long.
    pub fn least_time_ms(&self, from: &Joints, to: &Joints) -> f64 {
        let (a, b) = (from.to_array(), to.to_array());
        (0..MOTORS)
            .filter(|&i| (b[i] - a[i]).abs() >= DEADBAND[i])
            .map(|i| {
                let delta = b[i] - a[i];
                let rate = self.rate(i, if delta > 0.0 { 1 } else { -1 });
                self.cfg.rates[i].lag_ms + delta.abs() / rate * 1000.0
            })
            .fold(0.0, f64::max)
    }

    /// The least time (ms) of a path through `waypoints` in order
    /// ([`MotorModel::least_time_ms`] of each leg, summed).
    pub fn least_path_ms(&self, waypoints: &[Joints]) -> f64 {
        waypoints
            .windows(2)
            .map(|w| self.least_time_ms(&w[0], &w[1]))
            .sum()
    }
}

/// Dead reckoning from the ms the device reports each motor actually ran.
#[derive(Debug, Clone, PartialEq)]
pub struct JointTracker {
    pub model: MotorModel,
}

impl JointTracker {
    pub fn new(model: MotorModel) -> Self {
        JointTracker { model }
    }

    /// The state after a move in which motor i ran `ran_ms[i]` ms (signed).
    /// Joints are clamped to their limits: the arm stalls at its stops.
    pub fn apply(&self, state: &JointState, ran_ms: &MotorCommand) -> JointState {
        let mut a = state.joints.to_array();
        let mut dirs = state.last_dir;
        for i in 0..MOTORS {
            let lag = self.model.cfg.rates[i].lag_ms;
            let ms = ran_ms[i];
            if ms == 0 {
                continue;
            }
            let dir: i8 = if ms > 0 { 1 } else { -1 };
            let rate = self.model.rate(i, dir);
            let mut effective = ms.unsigned_abs() as f64 - lag;
            if effective <= 0.0 {
                continue;
            }
            if dirs[i] != 0 && dirs[i] != dir {
                let take_up = self.model.cfg.rates[i].backlash / rate * 1000.0;
                effective -= take_up;
            }
            dirs[i] = dir;
            if effective <= 0.0 {
                continue;
            }
            let lim = self.model.limit(i);
            a[i] = (a[i] + dir as f64 * rate * effective / 1000.0).clamp(lim.min, lim.max);
        }
        JointState {
            joints: Joints::from_array(a),
            last_dir: dirs,
        }
    }
}
