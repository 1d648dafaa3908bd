//! The gripper marker as the measuring instrument of a real arm, which has no
//! encoders: the calibrated camera's picture of the ball (docs/marker.md)
//! gives joint angles for the motor calibration and the tip position for the
//! repeatability test.
//!
//! One picture gives the ball's pixel, two numbers. The calibration moves
//! one joint at a time, so the probe fits that joint alone: the angle whose
//! modelled ball position projects closest to the seen pixel, with the
//! others held where dead reckoning puts them. Their errors (a few degrees
//! after the move to the calibration pose) shift the fitted angle by about
//! the same amount before and after a pulse, so the travel a pulse caused,
//! which is all the calibration needs, is hardly affected.
//!
//! [`marker_plan`] finds the pose the pulses run from: one where the camera
//! sees the ball move with every joint over the whole of its pulses, the arm
//! never hides the ball and the fingers stay off the table and out of the
//! keep-out zones. The ball sits on the hand, so it does not see the fingers
//! open: a second ball on a finger (`[marker] finger_colour`) measures the
//! gripper; without one the gripper keeps its nominal timing.
//!
//! The joint fits of single pictures are only the start: after each joint,
//! [`JointProbe::refine`] smooths over the whole record (docs/marker.md).

use crate::arm::estimate::{MOVE_LAG_SD_MS, MOVE_RATE_SD};
use nalgebra::{Point3, Vector3};

use super::eyes::{marker_blob_anywhere, next_frame};
use super::measure::{
    CalEvent, CalibrationPlan, JointProbe, MeasureError, MotorFit, ProbeError, Refinement,
    TipProbe, replay_drifting, tracking_model,
};
use crate::arm::motion::MotorModel;
use crate::arm::{ArmModel, Joints, MOTORS};
use crate::config::{CellConfig, FingerMarker, MOTOR_NAMES, MarkerConfig, MotorModelConfig};
use crate::vision::FrameSource;
use crate::vision::calibration::TableMap;
use crate::vision::marker::SIGHT_SD_PX;

/// A fit that leaves the seen ball farther than this (px) from anywhere the
/// joint can put it, once the first sighting's leftover is taken off, is
/// refused: the blob is not the ball, or something else moved. (The
/// leftover itself changes as the joint moves, by up to the leftover times
/// the joint's travel in radians: the others' errors turn with it.)
pub const MAX_RESIDUAL_PX: f64 = 40.0;

/// The first sighting at a pose may be this far (px) from anywhere the
/// joint can put the ball: the other joints' dead-reckoning error.
pub const MAX_ANCHOR_PX: f64 = 80.0;

/// The long calibration pulse with the marker per joint (deg): shorter than
/// with `SIM POSE` (30), so that the ball stays in view and the fingers off
/// the table over all the pulses. (A longer one for the wrist, which moves
/// the ball least, fits the shipped cell only at 12 deg, from a pose where
/// the ball moves less per degree; it measured the wrist worse.)
pub const MARKER_LONG_DEG: [f64; 4] = [9.0; 4];

/// How many times each joint's pulses run with the marker (see
/// [`CalibrationPlan::repeats`]): the pulses are short, and each one's
/// travel scatters by the motors' move-to-move noise (docs/marker.md: the
/// worst rate error over 20 twins went from 9.8 % with one round to 6.9 %
/// with five).
pub const MARKER_REPEATS: usize = 5;

/// The pose search allows for the real rates being this much faster than
/// the nominal ones (the pulses are timed from the nominal model).
const RATE_MARGIN: f64 = 1.25;

/// Each joint is searched this far either side of its guess (rad).
const SEARCH_RAD: f64 = 45.0 * std::f64::consts::PI / 180.0;

/// Least movement of the ball in the picture per degree of any joint, over
/// the joint's pulses, for a pose to be used (px/deg).
pub const MIN_PX_PER_DEG: f64 = 0.3;

/// Least movement of the finger marker in the picture per cm of the
/// gripper's opening, over its pulses (px/cm).
pub const MIN_PX_PER_CM: f64 = 3.0;

/// Lowest any part of the chain, the fingertips and the ball may come over
/// the calibration pulses (cm above the table).
const CLEAR_CM: f64 = 3.0;

/// The pulses keep this far inside the configured joint limits (deg): the
/// real end stops are not known to better than a few degrees.
const LIMIT_MARGIN_DEG: f64 = 5.0;

/// The whole ball must show this far inside the picture's edges (px): a
/// ball the edge cuts has its centroid pulled inward. (With only its centre
/// 25 px inside, the ball was cut at the wrist's and elbow's shipped poses,
/// and the shoulder's rates came out up to 6.9 % low over 20 twins; with
/// the whole ball inside, within 3.8 %.)
const EDGE_PX: f64 = 25.0;

/// The ball must stay this far from the camera (cm): nearer, it fills the
/// search window.
pub const MIN_CAMERA_CM: f64 = 10.0;

/// Measures joints and the tip through the camera and the gripper marker.
pub struct MarkerProbe<F: FrameSource> {
    source: F,
    map: TableMap,
    marker: MarkerConfig,
    arm: ArmModel,
    /// pictures looked at
    pub looks: usize,
    /// the joint being measured, the guesses of the others, and the part
    /// of the first sighting that no value of the joint explains (px)
    anchor: Option<(usize, Joints, [f64; 2])>,
    /// the pixel of the last sighting
    last: Option<[f64; 2]>,
    /// where the last refinement ended: the next one starts there
    warm: Option<WarmStart>,
}

/// What a refinement found, for the next one to start from.
struct WarmStart {
    /// the record it saw: a later refinement starts from it only if its
    /// record goes on from this one
    record: Vec<CalEvent>,
    /// its motor parameters (packed)
    theta: Vec<f64>,
    /// its deviation of each move from the model (rad per rotary joint, by
    /// event of `record`)
    drift: Vec<[f64; 4]>,
}

/// Where the model puts the ball that measures joint `i` (the finger marker
/// for the gripper, if there is one; the gripper marker otherwise), table
/// cm, for joints `j`.
fn ball_table(arm: &ArmModel, mk: &MarkerConfig, i: usize, j: &Joints) -> [f64; 3] {
    match finger_for(mk, i) {
        Some(f) => arm.finger_marker_table(j, f.radius_cm),
        None => arm.marker_table(j, mk.offset_cm),
    }
}

/// The finger marker, if it is the ball that measures joint `i` (the
/// gripper, on a cell that has one).
fn finger_for(mk: &MarkerConfig, i: usize) -> Option<FingerMarker> {
    mk.finger.filter(|_| i == 4)
}

/// Whether `a` and `b` agree on every joint but `i`.
fn same_but(a: &Joints, b: &Joints, i: usize) -> bool {
    let (a, b) = (a.to_array(), b.to_array());
    (0..MOTORS).all(|k| k == i || (a[k] - b[k]).abs() < 1e-9)
}

impl<F: FrameSource> MarkerProbe<F> {
    pub fn new(cfg: &CellConfig, source: F, map: TableMap) -> Self {
        MarkerProbe {
            source,
            map,
            marker: cfg.marker,
            arm: ArmModel::from_config(cfg),
            looks: 0,
            anchor: None,
            last: None,
            warm: None,
        }
    }

    /// Where the model puts the ball that measures joint `i` in the
    /// picture, for joints `j`.
    fn ball_px(&self, i: usize, j: &Joints) -> Option<[f64; 2]> {
        self.map.project(ball_table(&self.arm, &self.marker, i, j))
    }

    /// The ball that measures joint `i`, as a marker config to look for.
    fn ball(&self, i: usize) -> MarkerConfig {
        match finger_for(&self.marker, i) {
            Some(f) => MarkerConfig {
                colour: f.colour,
                radius_cm: f.radius_cm,
                ..self.marker
            },
            None => self.marker,
        }
    }

    /// The ball's pixel in a new picture, looked for within `search_px`
    /// of where `expect_cm` shows and, failing that, in the whole picture
    /// (the ball's colour is the only one of its kind in the cell; dead
    /// reckoning before calibration can be many centimetres off).
    fn seen_px(
        &mut self,
        ball: MarkerConfig,
        expect_cm: [f64; 3],
        search_px: f64,
    ) -> Result<[f64; 2], ProbeError> {
        let err = ProbeError::Eyes;
        let frame = next_frame(&mut self.source).map_err(err)?;
        self.looks += 1;
        let mk = MarkerConfig { search_px, ..ball };
        if let Some((b, _)) =
            marker_blob_anywhere(&frame, &self.map, &mk, expect_cm).map_err(err)?
        {
            return Ok(b.center_px);
        }
        let (what, key) = if ball.colour == self.marker.colour {
            ("gripper marker", "colour")
        } else {
            ("finger marker", "finger_colour")
        };
        Err(ProbeError::NotSeen {
            what,
            key,
            search_px,
            expect_cm,
        })
    }

    /// The value of joint `i` that puts the ball closest to `seen`, the
    /// others at `guess`, and the distance left (px).
    fn fit_joint(&self, i: usize, guess: &Joints, seen: [f64; 2]) -> Option<(f64, f64)> {
        let g = guess.to_array();
        let cost = |t: f64| {
            let mut a = g;
            a[i] = t;
            match self.ball_px(i, &Joints::from_array(a)) {
                Some(p) => (p[0] - seen[0]).powi(2) + (p[1] - seen[1]).powi(2),
                None => f64::INFINITY,
            }
        };
        // rotary joints +-45 deg in quarter degrees; the gripper over its
        // whole range in 0.02 cm (the fingers stop opening it below 0)
        let (lo, step, n) = if i == 4 {
            let r = self.arm.limits.gripper_cm;
            (r.min, 0.02, ((r.max - r.min) / 0.02).round() as usize)
        } else {
            let step = 0.25f64.to_radians();
            (
                g[i] - SEARCH_RAD,
                step,
                (2.0 * SEARCH_RAD / step).round() as usize,
            )
        };
        let (mut best, mut best_c) = (g[i], f64::INFINITY);
        for k in 0..=n {
            let t = lo + k as f64 * step;
            let c = cost(t);
            if c < best_c {
                (best, best_c) = (t, c);
            }
        }
        if !best_c.is_finite() {
            return None;
        }
        // golden-section refinement inside the best coarse step
        let phi = (5f64.sqrt() - 1.0) / 2.0;
        let (mut a, mut b) = (best - step, best + step);
        let mut x1 = b - phi * (b - a);
        let mut x2 = a + phi * (b - a);
        let (mut c1, mut c2) = (cost(x1), cost(x2));
        for _ in 0..40 {
            if c1 < c2 {
                b = x2;
                (x2, c2) = (x1, c1);
                x1 = b - phi * (b - a);
                c1 = cost(x1);
            } else {
                a = x1;
                (x1, c1) = (x2, c2);
                x2 = a + phi * (b - a);
                c2 = cost(x2);
            }
        }
        let t = (a + b) / 2.0;
        Some((t, cost(t).sqrt()))
    }
}

impl<F: FrameSource> JointProbe for MarkerProbe<F> {
    fn measures(&self, i: usize) -> bool {
        i < 4 || (i == 4 && self.marker.finger.is_some())
    }

    fn last_px(&self) -> Option<[f64; 2]> {
        self.last
    }

    /// The pulse fits see each joint alone, with the others where dead
    /// reckoning put them, and their errors scale what the camera sees of
    /// the joint's travel. This fits every measured motor's rates, lag and
    /// backlash at once to every sighting, replaying all that ran from home
    /// (the one pose that is known), by Levenberg-Marquardt from the pulse
    /// fits.
    ///
    /// It is a smoother, not one replay: each move may have run a little
    /// more or less than the model says (a DC motor's travel scatters from
    /// move to move: [`MOVE_RATE_SD`], [`MOVE_LAG_SD_MS`]), so each rotary
    /// joint a move ran gets an unknown deviation with that scatter as its
    /// prior. Without them the scatter of the long moves between poses,
    /// a degree or more, carried on into every later sighting and was
    /// forced into the rates.
    fn refine(
        &mut self,
        start: &Joints,
        record: &[CalEvent],
        base: &MotorModelConfig,
        prior: &[MotorFit; MOTORS],
        fits: &mut [MotorFit; MOTORS],
    ) -> Option<Refinement> {
        if self
            .warm
            .as_ref()
            .is_some_and(|w| !record.starts_with(&w.record))
        {
            // another calibration's record: nothing to start from
            self.warm = None;
        }
        // every rotary motor: those not yet pulsed are still seen through
        // the moves to the poses, and left at nominal their errors would be
        // blamed on the others
        let joints: Vec<usize> = (0..4).collect();
        let sightings = record
            .iter()
            .filter(|e| matches!(e, CalEvent::Seen(_)))
            .count();
        if sightings < 8 {
            return None;
        }
        let limits = self.arm.limits;
        let theta0 = pack(fits, &joints);
        let centre = pack(prior, &joints);
        let sd: Vec<f64> = joints
            .iter()
            .flat_map(|&i| {
                if prior[i].measured {
                    PULSED_SD
                } else {
                    NOMINAL_SD
                }
            })
            .collect();
        let base_model = MotorModel::new(*base, limits);
        let fits0 = *fits;
        let model_of = |theta: &[f64]| {
            let mut f = fits0;
            unpack(theta, &joints, &mut f);
            tracking_model(&f, true, &base_model)
        };
        // one unknown per move and rotary joint it ran: (event, joint, sd)
        let drifts = move_scatter(&model_of(&theta0), record);
        let nt = theta0.len();
        let drift_of = |w: &[f64]| {
            let mut d = vec![[0.0; 4]; record.len()];
            for (&(k, i, _), v) in drifts.iter().zip(w) {
                d[k][i] = *v;
            }
            d
        };
        let residuals = |x: &[f64]| -> Vec<f64> {
            let (theta, w) = x.split_at(nt);
            let mut r = Vec::with_capacity(2 * sightings + x.len());
            replay_drifting(
                &model_of(theta),
                start,
                record,
                &drift_of(w),
                |j, px| match self.ball_px(0, j) {
                    Some(p) => {
                        r.push((p[0] - px[0]) / SIGHT_SD_PX);
                        r.push((p[1] - px[1]) / SIGHT_SD_PX);
                    }
                    None => r.extend([1e3, 1e3]),
                },
            );
            // priors: the pulse fits of the joints pulsed so far, nominal
            // for the others; each move's deviation about none
            for ((t, c), sd) in theta.iter().zip(&centre).zip(&sd) {
                r.push((t - c) / sd);
            }
            for (v, &(_, _, sd)) in w.iter().zip(&drifts) {
                r.push(v / sd);
            }
            r
        };
        let rms = |r: &[f64]| {
            let px = &r[..2 * sightings];
            SIGHT_SD_PX * (px.iter().map(|v| v * v).sum::<f64>() / sightings as f64).sqrt()
        };
        // From the last refinement's deviations (the record only grows),
        // with this joint's pulse fits and with the last refinement's
        // parameters: the pulse fits of a joint that moves the arm far (the
        // shoulder) can be far from what explains the moves before, and
        // one start alone then ends in a poor minimum.
        let drift0: Vec<f64> = drifts
            .iter()
            .map(|&(k, i, _)| {
                self.warm
                    .as_ref()
                    .and_then(|w| w.drift.get(k))
                    .map_or(0.0, |d| d[i])
            })
            .collect();
        let cost = |x: &[f64]| residuals(x).iter().map(|v| v * v).sum::<f64>();
        let mut starts = vec![theta0];
        starts.extend(self.warm.as_ref().map(|w| w.theta.clone()));
        let mut best: Option<(f64, Vec<f64>)> = None;
        let mut before = f64::INFINITY;
        for theta in starts {
            let mut x0 = theta;
            x0.extend(&drift0);
            before = before.min(rms(&residuals(&x0)));
            let x = levenberg_marquardt(&residuals, x0);
            let c = cost(&x);
            if c.is_finite() && best.as_ref().is_none_or(|(b, _)| c < *b) {
                best = Some((c, x));
            }
        }
        let Some((_, x)) = best else {
            return Some(Refinement {
                sightings,
                rms_px: before,
                end: None,
            });
        };
        let final_r = residuals(&x);
        let after = rms(&final_r);
        if tracing::enabled!(tracing::Level::TRACE) {
            let mut worst: Vec<(usize, f64)> = final_r[..2 * sightings]
                .chunks(2)
                .map(|p| SIGHT_SD_PX * p[0].hypot(p[1]))
                .enumerate()
                .collect();
            worst.sort_by(|a, b| b.1.total_cmp(&a.1));
            worst.truncate(6);
            tracing::trace!(
                ?worst,
                "marker calibration: the sightings farthest from the model (index, px)"
            );
        }
        tracing::debug!(
            before,
            after,
            sightings,
            moves = drifts.len(),
            "marker calibration refined"
        );
        if !(after.is_finite() && after <= before) {
            return Some(Refinement {
                sightings,
                rms_px: before,
                end: None,
            });
        }
        let (theta, w) = x.split_at(nt);
        unpack(theta, &joints, fits);
        let drift = drift_of(w);
        let end = replay_drifting(&model_of(theta), start, record, &drift, |_, _| {});
        self.warm = Some(WarmStart {
            record: record.to_vec(),
            theta: theta.to_vec(),
            drift,
        });
        Some(Refinement {
            sightings,
            rms_px: after,
            end: Some(end),
        })
    }

    fn joint(&mut self, i: usize, guess: &Joints) -> Result<f64, ProbeError> {
        if !self.measures(i) {
            return Err(ProbeError::NoFingerMarker {
                joint: MOTOR_NAMES.get(i).copied().unwrap_or("motor"),
            });
        }
        // The other joints' errors shift the ball by about the same pixels
        // all through one joint's pulses: the first sighting at a pose
        // measures that shift, and later ones are corrected by it.
        let anchored = match self.anchor {
            Some((k, others, offset)) if k == i && same_but(&others, guess, i) => Some(offset),
            _ => None,
        };
        let offset = anchored.unwrap_or([0.0, 0.0]);
        let ball = self.ball(i);
        let expect = ball_table(&self.arm, &self.marker, i, guess);
        let search = self.marker.search_px + offset[0].hypot(offset[1]);
        let seen = self.seen_px(ball, expect, search)?;
        // the record's sightings are of the gripper marker; the finger
        // marker's are not refined over
        self.last = (i < 4).then_some(seen);
        let corrected = [seen[0] - offset[0], seen[1] - offset[1]];
        // The gripper moves its ball little (about 14 px/cm at the shipped
        // pose), so at the first sighting the other joints' errors would be
        // taken for a wrong opening: the opening has not changed since
        // home, so it is taken as dead reckoning has it, and the whole
        // difference anchors the later sightings.
        let fit = match (i, anchored) {
            (4, None) => self.map.project(expect).map(|_| (guess.gripper_cm, 0.0)),
            _ => self.fit_joint(i, guess, corrected),
        };
        let Some((t, residual)) = fit else {
            return Err(ProbeError::OutOfView {
                joint: MOTOR_NAMES[i],
            });
        };
        // degrees for a rotary joint, cm for the gripper
        let shown = |v: f64| if i < 4 { v.to_degrees() } else { v };
        tracing::debug!(
            joint = MOTOR_NAMES[i],
            guess = shown(guess.to_array()[i]),
            fit = shown(t),
            seen = ?seen,
            offset = ?offset,
            residual,
            "marker probe"
        );
        let limit = if anchored.is_some() {
            MAX_RESIDUAL_PX
        } else {
            MAX_ANCHOR_PX
        };
        if residual > limit {
            return Err(ProbeError::FarFromModel {
                joint: MOTOR_NAMES[i],
                seen_px: seen,
                residual_px: residual,
                limit_px: limit,
            });
        }
        if anchored.is_none() {
            let mut a = guess.to_array();
            a[i] = t;
            let p = self.ball_px(i, &Joints::from_array(a)).unwrap_or(corrected);
            self.anchor = Some((i, *guess, [seen[0] - p[0], seen[1] - p[1]]));
        }
        Ok(t)
    }
}

impl<F: FrameSource> TipProbe for MarkerProbe<F> {
    /// The ball's table position at the height the planned pose gives it,
    /// plus the planned offset from ball to tip (none with the gripper
    /// straight down: the ball is on the gripper's axis). A tip that is off
    /// in height as well is measured off by about that error times the
    /// ball's distance from the optical axis over its depth.
    fn tip_cm(&mut self, planned: &Joints) -> Result<[f64; 3], ProbeError> {
        let m = self.arm.marker_table(planned, self.marker.offset_cm);
        let tip = self.arm.tip_table(planned);
        let seen = self.seen_px(self.marker, m, self.marker.search_px)?;
        let [x, y] = self
            .map
            .px_to_table_at(seen, m[2])
            .ok_or_else(|| ProbeError::OffPlane {
                seen_px: seen,
                height_cm: m[2],
            })?;
        Ok([x + tip.x - m[0], y + tip.y - m[1], tip.z])
    }
}

/// For each move of the record and rotary joint it ran: the event's index,
/// the joint and the scatter (sd, rad) of its travel under `model`.
fn move_scatter(model: &MotorModel, record: &[CalEvent]) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    for (k, e) in record.iter().enumerate() {
        let CalEvent::Ran(cmd) = e else { continue };
        for (i, &ms) in cmd.iter().enumerate().take(4) {
            if ms == 0 {
                continue;
            }
            let rate = model.rate(i, if ms > 0 { 1 } else { -1 });
            let travel =
                rate * (f64::from(ms.unsigned_abs()) - model.cfg.rates[i].lag_ms).max(0.0) / 1000.0;
            let sd = (MOVE_RATE_SD * travel).hypot(rate * MOVE_LAG_SD_MS / 1000.0);
            out.push((k, i, sd.max(1e-5)));
        }
    }
    out
}

/// Prior standard deviations of the refined parameters of a joint not yet
/// pulsed, about nominal: ln of each rate, lag (ms), backlash (rad).
const NOMINAL_SD: [f64; 4] = [0.3, 0.3, 100.0, 3.0 * std::f64::consts::PI / 180.0];

/// The same about a pulsed joint's own pulse fit. Tighter: the fit over all
/// sightings should correct the pulse fit's bias (the other joints' errors
/// at its pose, a few per cent), not let a joint that moves the ball little
/// (the wrist, 2 cm per radian) absorb what the model gets wrong elsewhere;
/// left at 30 % it drifted the wrist's rates 20 % off on one twin.
const PULSED_SD: [f64; 4] = [0.08, 0.08, 40.0, 1.5 * std::f64::consts::PI / 180.0];

/// The refined parameters of `joints`: ln up rate, ln down rate, lag ms,
/// backlash rad.
fn pack(fits: &[MotorFit; MOTORS], joints: &[usize]) -> Vec<f64> {
    joints
        .iter()
        .flat_map(|&i| {
            let f = &fits[i];
            [
                f.up_per_s.max(1e-6).ln(),
                f.down_per_s.max(1e-6).ln(),
                (f.lag_up_ms + f.lag_down_ms) / 2.0,
                f.backlash,
            ]
        })
        .collect()
}

fn unpack(theta: &[f64], joints: &[usize], fits: &mut [MotorFit; MOTORS]) {
    for (k, &i) in joints.iter().enumerate() {
        let t = &theta[4 * k..4 * k + 4];
        let f = &mut fits[i];
        f.up_per_s = t[0].exp();
        f.down_per_s = t[1].exp();
        f.lag_up_ms = t[2].max(0.0);
        f.lag_down_ms = t[2].max(0.0);
        f.backlash = t[3].max(0.0);
    }
}

/// Iterations of [`levenberg_marquardt`] at most.
const LM_ITERATIONS: usize = 30;

/// Minimise the sum of squares of `f` from `x0` (forward-difference
/// Jacobian; at most [`LM_ITERATIONS`] iterations).
fn levenberg_marquardt(f: &dyn Fn(&[f64]) -> Vec<f64>, x0: Vec<f64>) -> Vec<f64> {
    use nalgebra::{DMatrix, DVector};
    let n = x0.len();
    let mut x = x0;
    let mut r = DVector::from_vec(f(&x));
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    for _ in 0..LM_ITERATIONS {
        let mut jac = DMatrix::zeros(r.len(), n);
        for k in 0..n {
            let h = 1e-6 * x[k].abs().max(1e-3);
            let mut xp = x.clone();
            xp[k] += h;
            let rp = DVector::from_vec(f(&xp));
            if rp.len() != r.len() {
                return x;
            }
            jac.set_column(k, &((rp - &r) / h));
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &r;
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for k in 0..n {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-9);
            }
            let Some(step) = a.lu().solve(&(-&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let xn: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            let rn = DVector::from_vec(f(&xn));
            let cn = rn.norm_squared();
            if cn.is_finite() && cn < cost {
                let done = (cost - cn) < 1e-10 * cost.max(1e-12);
                (x, r, cost) = (xn, rn, cn);
                lambda = (lambda / 3.0).max(1e-9);
                improved = !done;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    x
}

/// Closest distance between segments `p0-p1` and `q0-q1`.
fn segment_distance(p0: Vector3<f64>, p1: Vector3<f64>, q0: Vector3<f64>, q1: Vector3<f64>) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let (a, e, f) = (d1.dot(&d1), d2.dot(&d2), d2.dot(&r));
    let eps = 1e-12;
    let (s, t) = if a <= eps && e <= eps {
        (0.0, 0.0)
    } else if a <= eps {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= eps {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s = if denom > eps {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    ((p0 + d1 * s) - (q0 + d2 * t)).norm()
}

/// Whether the pose is safe for the calibration and the camera sees the
/// ball whole.
fn usable(arm: &ArmModel, map: &TableMap, mk: &MarkerConfig, j: &Joints) -> bool {
    unusable(arm, map, mk, j).is_none()
}

/// Why the pose is not usable, if it is not.
fn unusable(arm: &ArmModel, map: &TableMap, mk: &MarkerConfig, j: &Joints) -> Option<&'static str> {
    let a = j.to_array();
    let margin = LIMIT_MARGIN_DEG.to_radians();
    if (0..4).any(|i| {
        let r = arm.limits.rotary_rad[i];
        a[i] < r.min + margin || a[i] > r.max - margin
    }) {
        return Some("joint limit");
    }
    let (sb, cb) = j.base_rad.sin_cos();
    let chain = arm.planar_chain(j);
    let m = arm.marker_table(j, mk.offset_cm);
    let m = Vector3::new(m[0], m[1], m[2]);
    let pts: Vec<Point3<f64>> = chain[1..]
        .iter()
        .map(|&(r, z)| arm.base_to_table(Point3::new(r * cb, r * sb, z)))
        .chain(std::iter::once(Point3::from(m)))
        .collect();
    if pts.iter().any(|p| p.z < CLEAR_CM) {
        return Some("low");
    }
    if pts.iter().any(|p| arm.keepout_at(*p).is_some()) {
        return Some("keep-out");
    }
    ball_unseen(arm, map, j, m, mk.radius_cm)
}

/// Why the camera cannot see a ball of `radius_cm` at `m` (table cm) with
/// the arm at `j`, if it cannot: not wholly in view ([`EDGE_PX`]), too near
/// the camera, or hidden by the arm (its centre, or more than one of eight
/// rim points).
fn ball_unseen(
    arm: &ArmModel,
    map: &TableMap,
    j: &Joints,
    m: Vector3<f64>,
    radius_cm: f64,
) -> Option<&'static str> {
    let Some(px) = map.project([m.x, m.y, m.z]) else {
        return Some("behind the camera");
    };
    let (w, h) = (map.camera.width_px as f64, map.camera.height_px as f64);
    // the whole ball, and EDGE_PX more, inside the picture
    let e = EDGE_PX + map.camera.fx * radius_cm / map.distance_cm([m.x, m.y, m.z]).max(1.0);
    if !(px[0] >= e && px[0] <= w - e && px[1] >= e && px[1] <= h - e) {
        return Some("out of view");
    }
    let c = map.camera_centre_cm();
    let c = Vector3::new(c[0], c[1], c[2]);
    if (c - m).norm() < MIN_CAMERA_CM {
        return Some("near the camera");
    }
    let Some(d) = (c - m).try_normalize(1e-9) else {
        return Some("at the camera");
    };
    let u = d
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::x);
    let v = d.cross(&u);
    let parts = arm.body_capsules(j);
    let rim = (0..8).map(|k| {
        let a = k as f64 * std::f64::consts::FRAC_PI_4;
        m + (u * a.cos() + v * a.sin()) * radius_cm
    });
    let hidden = |from: Vector3<f64>| {
        parts
            .iter()
            .any(|&(a, b, r)| segment_distance(from, c, a, b) <= r + 0.1)
    };
    if hidden(m + d * radius_cm) || rim.filter(|p| hidden(*p)).count() > 1 {
        return Some("hidden");
    }
    None
}

/// Why the finger marker cannot measure the gripper at `j`, if it cannot:
/// unseen, or below the clearance.
fn finger_unusable(
    arm: &ArmModel,
    map: &TableMap,
    f: &FingerMarker,
    j: &Joints,
) -> Option<&'static str> {
    let p = arm.finger_marker_table(j, f.radius_cm);
    if p[2] < CLEAR_CM {
        return Some("low");
    }
    ball_unseen(arm, map, j, Vector3::new(p[0], p[1], p[2]), f.radius_cm)
}

/// How far the ball that measures joint `i` moves in the picture (px) per
/// degree of a rotary joint, or per cm of the gripper (the finger marker).
fn px_per_unit(arm: &ArmModel, map: &TableMap, mk: &MarkerConfig, j: &Joints, i: usize) -> f64 {
    let ball = |j: &Joints| ball_table(arm, mk, i, j);
    // per degree of a rotary joint, per cm (here per 0.1 cm, times ten) of
    // the gripper
    let (step, scale) = if i == 4 {
        (0.1, 10.0)
    } else {
        (1f64.to_radians(), 1.0)
    };
    let mut a = j.to_array();
    let p0 = map.project(ball(j));
    a[i] += step;
    let p1 = map.project(ball(&Joints::from_array(a)));
    match (p0, p1) {
        (Some(p), Some(q)) => scale * (p[0] - q[0]).hypot(p[1] - q[1]),
        _ => 0.0,
    }
}

/// The calibration plan for measuring by the marker: for each joint, the
/// pose on a 10-degree grid where the camera sees the ball move most with
/// that joint (its least px/deg over the pulses, at least
/// [`MIN_PX_PER_DEG`]), with the ball in view, unhidden and at least
/// [`MIN_CAMERA_CM`] from the camera, and the arm clear of the table
/// ([`CLEAR_CM`]) and the keep-out zones over the whole of the pulses,
/// allowing for rates up to 25 % above nominal. With a finger marker the
/// gripper gets a pose too, where the finger ball stays in view, unhidden
/// and 3 cm above the table over the gripper's pulses and moves at least
/// [`MIN_PX_PER_CM`]; without one the gripper is not measured and its
/// pose is the base's.
pub fn marker_plan(
    cfg: &CellConfig,
    map: &TableMap,
    nominal: &MotorModelConfig,
) -> Result<CalibrationPlan, MeasureError> {
    let arm = ArmModel::from_config(cfg);
    let mk = &cfg.marker;
    let deg = |d: i32| (d as f64).to_radians();
    let mut plan = CalibrationPlan::new([cfg.home; MOTORS], MARKER_LONG_DEG, nominal);
    plan.repeats = MARKER_REPEATS;
    let mut best: [Option<(f64, Joints)>; MOTORS] = [None; MOTORS];
    let measured = if mk.finger.is_some() {
        MOTORS
    } else {
        MOTORS - 1
    };
    let mut tried = 0usize;
    for b in (-40..=40).step_by(10) {
        for s in (0..=120).step_by(10) {
            for e in (-130..=100).step_by(10) {
                for w in (-100..=20).step_by(10) {
                    tried += 1;
                    let pose = Joints {
                        base_rad: deg(b),
                        shoulder_rad: deg(s),
                        elbow_rad: deg(e),
                        wrist_rad: deg(w),
                        gripper_cm: cfg.home.gripper_cm,
                    };
                    if !usable(&arm, map, mk, &pose) {
                        continue;
                    }
                    for (i, slot) in best.iter_mut().enumerate().take(measured) {
                        if let Some(score) = sweep_score(&arm, map, mk, &plan, &pose, i)
                            && slot.is_none_or(|(s, _)| score > s)
                        {
                            *slot = Some((score, pose));
                        }
                    }
                }
            }
        }
    }
    for i in 0..measured {
        let Some((_, pose)) = best[i] else {
            let (ball, least) = if i == 4 {
                ("finger marker", format!("{MIN_PX_PER_CM} px/cm"))
            } else {
                ("marker", format!("{MIN_PX_PER_DEG} px/deg"))
            };
            return Err(MeasureError::NoPose(format!(
                "none of {tried} poses keeps the {ball} in view and unhidden while the {} moves it at least {least}, with the arm {CLEAR_CM} cm above the table over the pulses: check [marker], [table] and the camera calibration",
                MOTOR_NAMES[i]
            )));
        };
        plan.poses[i] = pose;
    }
    if measured < MOTORS {
        plan.poses[MOTORS - 1] = plan.poses[0];
    }
    Ok(plan)
}

/// Joint `i`'s least px/deg over its pulses from `pose`; `None` if any
/// pose on the way is not usable.
fn sweep_score(
    arm: &ArmModel,
    map: &TableMap,
    mk: &MarkerConfig,
    plan: &CalibrationPlan,
    pose: &Joints,
    i: usize,
) -> Option<f64> {
    const SAMPLES: usize = 8;
    let (lo, hi) = plan.excursion(i);
    let (lo, hi) = (lo * RATE_MARGIN, hi * RATE_MARGIN);
    let mut least = f64::INFINITY;
    for k in 0..=SAMPLES {
        let mut a = pose.to_array();
        a[i] += lo + (hi - lo) * k as f64 / SAMPLES as f64;
        let j = Joints::from_array(a);
        if !usable(arm, map, mk, &j) {
            return None;
        }
        if i == 4 {
            let f = mk.finger.as_ref()?;
            if finger_unusable(arm, map, f, &j).is_some() {
                return None;
            }
        }
        least = least.min(px_per_unit(arm, map, mk, &j, i));
    }
    let floor = if i == 4 {
        MIN_PX_PER_CM
    } else {
        MIN_PX_PER_DEG
    };
    (least >= floor).then_some(least)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn segment_distance_cases() {
        // crossing at right angles, 2 apart
        let d = segment_distance(
            v(-1.0, 0.0, 0.0),
            v(1.0, 0.0, 0.0),
            v(0.0, -1.0, 2.0),
            v(0.0, 1.0, 2.0),
        );
        assert!((d - 2.0).abs() < 1e-12, "{d}");
        // parallel, offset along their length: end to end
        let d = segment_distance(
            v(0.0, 0.0, 0.0),
            v(1.0, 0.0, 0.0),
            v(3.0, 1.0, 0.0),
            v(4.0, 1.0, 0.0),
        );
        assert!((d - 5f64.sqrt()).abs() < 1e-12, "{d}");
        // a point and a segment
        let d = segment_distance(
            v(0.5, 3.0, 0.0),
            v(0.5, 3.0, 0.0),
            v(0.0, 0.0, 0.0),
            v(1.0, 0.0, 0.0),
        );
        assert!((d - 3.0).abs() < 1e-12, "{d}");
        // touching
        let d = segment_distance(
            v(0.0, 0.0, 0.0),
            v(2.0, 2.0, 0.0),
            v(2.0, 0.0, 0.0),
            v(0.0, 2.0, 0.0),
        );
        assert!(d < 1e-12, "{d}");
    }

    fn shipped() -> (CellConfig, TableMap) {
        let cfg = CellConfig::default_cell().unwrap();
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let map = TableMap::from_config(&cfg, root).unwrap();
        (cfg, map)
    }

    #[test]
    fn the_shipped_cell_has_a_marker_calibration_pose() {
        let (cfg, map) = shipped();
        let plan = marker_plan(&cfg, &map, &cfg.motors).unwrap();
        let arm = ArmModel::from_config(&cfg);
        // each joint moves the ball visibly at its pose, which is in view
        for i in 0..4 {
            let pose = &plan.poses[i];
            let s = px_per_unit(&arm, &map, &cfg.marker, pose, i);
            assert!(s >= MIN_PX_PER_DEG, "joint {i}: {s} px/deg");
            assert!(usable(&arm, &map, &cfg.marker, pose));
            let m = arm.marker_table(pose, cfg.marker.offset_cm);
            let px = map.project(m).unwrap();
            let r = map.camera.fx * cfg.marker.radius_cm / map.distance_cm(m);
            eprintln!(
                "joint {i}: pose {:?}, {s:.2} px/deg, ball at {px:.0?} r {r:.0} px",
                pose.to_deg_array()
            );
        }
        // the shipped cell has a finger marker: the gripper has a pose where
        // the finger ball is seen and moves with the opening
        let f = cfg
            .marker
            .finger
            .expect("the shipped cell has a finger marker");
        let pose = &plan.poses[4];
        let s = px_per_unit(&arm, &map, &cfg.marker, pose, 4);
        assert!(s >= MIN_PX_PER_CM, "gripper: {s} px/cm");
        assert_eq!(finger_unusable(&arm, &map, &f, pose), None);
        assert!(usable(&arm, &map, &cfg.marker, pose));
        eprintln!("gripper: pose {:?}, {s:.2} px/cm", pose.to_deg_array());
        // without one, the gripper is not measured and waits at the base's
        let mut bare = cfg.clone();
        bare.marker.finger = None;
        let plan = marker_plan(&bare, &map, &bare.motors).unwrap();
        assert_eq!(plan.poses[4], plan.poses[0]);
    }

    #[test]
    fn hidden_or_low_poses_are_not_usable() {
        let (cfg, map) = shipped();
        let arm = ArmModel::from_config(&cfg);
        // the fingers on the table
        let low = Joints::from_deg(0.0, 0.0, 0.0, -90.0, 2.0);
        assert!(!usable(&arm, &map, &cfg.marker, &low));
        // gripper pointing up: the ball is under the hand, hidden from the camera
        let up = Joints::from_deg(0.0, 60.0, -60.0, 20.0, 2.0);
        let m = arm.marker_table(&up, cfg.marker.offset_cm);
        assert!(m[2] > CLEAR_CM);
        assert!(!usable(&arm, &map, &cfg.marker, &up));
        // a camera that cannot see the arm at all: no pose
        let mut far = cfg.clone();
        far.marker.offset_cm = 2.0;
        far.table.base_x_cm = 500.0;
        assert!(matches!(
            marker_plan(&far, &map, &cfg.motors),
            Err(MeasureError::NoPose(_))
        ));
    }

    struct NoFrames;

    impl FrameSource for NoFrames {
        fn next_frame(
            &mut self,
        ) -> Result<Option<crate::vision::Frame>, crate::vision::VisionError> {
            Ok(None)
        }
    }

    /// A record made without a camera: each joint driven to its pose by the
    /// nominal model and pulsed both ways (as many rounds as the shipped
    /// plan), on an arm whose rates are off
    /// nominal and whose every move scatters (1.5 % of its travel, drawn
    /// from a fixed sequence), with the ball's true pixel after each pulse.
    /// The smoother must find the true rates from it.
    #[test]
    fn the_smoother_finds_the_rates_through_each_moves_scatter() {
        use crate::arm::motion::{JointState, JointTracker, PlanMode};
        let (cfg, map) = shipped();
        let plan = marker_plan(&cfg, &map, &cfg.motors).unwrap();
        let factors = [[1.06, 0.95], [0.93, 1.08], [1.05, 0.92], [0.94, 1.07]];
        let mut true_cfg = cfg.motors;
        for (r, f) in true_cfg.rates.iter_mut().zip(factors) {
            r.up_per_s *= f[0];
            r.down_per_s *= f[1];
        }
        let nominal = MotorModel::new(cfg.motors, cfg.limits);
        let truth = JointTracker::new(MotorModel::new(true_cfg, cfg.limits));
        let arm = ArmModel::from_config(&cfg);
        let mut noise = (0..).map(|k: u32| {
            // a fixed sequence in [-1, 1]
            let x = (k.wrapping_mul(2_654_435_761) >> 8) as f64 / (1u32 << 24) as f64;
            2.0 * x - 1.0
        });
        let mut record = Vec::new();
        let mut real = JointState::at(cfg.home);
        let mut run = |cmd: [i32; MOTORS], real: &mut JointState, record: &mut Vec<CalEvent>| {
            let before = real.joints.to_array();
            let mut after = truth.apply(real, &cmd);
            let mut a = after.joints.to_array();
            for i in 0..4 {
                a[i] += 0.015 * 1.7 * (a[i] - before[i]) * noise.next().unwrap_or(0.0);
            }
            after.joints = Joints::from_array(a);
            *real = after;
            record.push(CalEvent::Ran(cmd));
        };
        let see = |real: &JointState, record: &mut Vec<CalEvent>| {
            let px = map
                .project(arm.marker_table(&real.joints, cfg.marker.offset_cm))
                .unwrap();
            record.push(CalEvent::Seen(px));
        };
        let mut believed = JointState::at(cfg.home);
        for i in 0..4 {
            let moves = nominal
                .plan(&believed, &plan.poses[i], PlanMode::Concurrent)
                .unwrap()
                .moves;
            for cmd in moves {
                run(cmd, &mut real, &mut record);
            }
            believed = JointState::at(plan.poses[i]);
            see(&real, &mut record);
            // as many rounds as the shipped plan runs
            for _ in 0..plan.repeats {
                for dir in [1, -1] {
                    for ms in [400, 600, 1000, 1000] {
                        let mut cmd = [0; MOTORS];
                        cmd[i] = dir * ms;
                        run(cmd, &mut real, &mut record);
                        see(&real, &mut record);
                    }
                }
            }
        }
        let start_fits = cfg.motors.rates.map(|r| MotorFit {
            up_per_s: r.up_per_s,
            down_per_s: r.down_per_s,
            lag_up_ms: r.lag_ms,
            lag_down_ms: r.lag_ms,
            backlash: r.backlash,
            measured: false,
        });
        let mut fits = start_fits;
        let mut probe = MarkerProbe::new(&cfg, NoFrames, map.clone());
        let r = probe
            .refine(&cfg.home, &record, &cfg.motors, &start_fits, &mut fits)
            .unwrap();
        assert!(r.rms_px < 0.5, "{r:?}");
        assert!(r.end.is_some());
        for i in 0..4 {
            for (k, got) in [fits[i].up_per_s, fits[i].down_per_s]
                .into_iter()
                .enumerate()
            {
                let r = true_cfg.rates[i];
                let want = if k == 0 { r.up_per_s } else { r.down_per_s };
                let err = (got / want - 1.0) * 100.0;
                eprintln!(
                    "joint {i} dir {k}: {err:+.2} % (nominal {:+.1} %)",
                    (1.0 / factors[i][k] - 1.0) * 100.0
                );
                assert!(err.abs() < 3.0, "joint {i} dir {k}: {err:+.2} %");
            }
        }
    }
}
