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
//! [`super::marker_plan`] finds the pose the pulses run from: one where the camera
//! sees the ball move with every joint over the whole of its pulses, the arm
//! never hides the ball and the fingers stay off the table and out of the
//! keep-out zones. The ball sits on the hand, so it does not see the fingers
//! open: a second ball on a finger (`[marker] finger_colour`) measures the
//! gripper; without one the gripper keeps its nominal timing.
//!
//! The joint fits of single pictures are only the start: after each joint,
//! [`JointProbe::refine`] smooths over the whole record (docs/marker.md).

use crate::arm::estimate::{BallRay, MOVE_LAG_SD_MS, MOVE_RATE_SD, PoseEstimate};

use super::eyes::{marker_blob_anywhere, next_frame, sight_ray};
use super::marker_plan::{ball_table, finger_for};
use super::measure::{
    CalEvent, JointProbe, MotorFit, NOMINAL_RATE_SD, PULSED_RATE_SD, ProbeError, Refinement,
    TipProbe, calibration_prior, correct_by_reading, replay_drifting, tracking_model,
};
use super::servo::{MarkerOutcome, correct_by_rays};
use crate::arm::motion::{JointState, MotorModel};
use crate::arm::{ArmModel, Joints, MOTORS};
use crate::config::{CellConfig, MOTOR_NAMES, MarkerConfig, MotorModelConfig};
use crate::solve::levenberg_marquardt;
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

/// How far the finger marker moves in the picture per cm of opening at the
/// shipped calibration pose (px; about 14, docs/marker.md), taken low.
const FINGER_PX_PER_CM: f64 = 10.0;

/// Each joint is searched this far either side of its guess (rad).
const SEARCH_RAD: f64 = 45.0 * std::f64::consts::PI / 180.0;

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

    /// Correct `est` by the gripper marker seen at `px`.
    fn correct_by_px(&self, px: [f64; 2], est: &mut PoseEstimate) -> MarkerOutcome {
        let Some(ray) = sight_ray(&self.map, px, SIGHT_SD_PX) else {
            return MarkerOutcome::NotSeen;
        };
        let ball = |j: &Joints| ball_table(&self.arm, &self.marker, 0, j);
        correct_by_rays(est, &[BallRay { ray, ball: &ball }])
    }

    /// The pose estimate at the end of `record`, filtered from `start`
    /// with `model`: each MOVE predicted, each sighting a correction (as
    /// the cell's estimate runs).
    fn filter_record(
        &self,
        model: &MotorModel,
        start: &Joints,
        record: &[CalEvent],
    ) -> PoseEstimate {
        let mut est = PoseEstimate::new(
            JointState::at(*start),
            &calibration_prior(),
            self.arm.limits,
        );
        for e in record {
            match e {
                CalEvent::Ran(cmd) => est.predict(model, cmd),
                CalEvent::Seen(px) => {
                    let outcome = self.correct_by_px(*px, &mut est);
                    if !matches!(outcome, MarkerOutcome::Corrected { .. }) {
                        tracing::debug!(
                            ?px,
                            ?outcome,
                            "marker calibration: a sighting not filtered"
                        );
                    }
                }
            }
        }
        est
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

    /// The ray through the gripper marker's last sighting; the finger
    /// marker's fit as a reading of the opening (its ball moves some 14 px
    /// per cm at the shipped pose: [`SIGHT_SD_PX`] over that).
    fn correct(&self, i: usize, value: f64, est: &mut PoseEstimate) -> MarkerOutcome {
        match (i, self.last) {
            (4, _) => correct_by_reading(est, i, value, SIGHT_SD_PX / FINGER_PX_PER_CM),
            (_, Some(px)) => self.correct_by_px(px, est),
            _ => MarkerOutcome::NotSeen,
        }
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
        let end = self.filter_record(&model_of(theta), start, record);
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
const NOMINAL_SD: [f64; 4] = [
    NOMINAL_RATE_SD,
    NOMINAL_RATE_SD,
    100.0,
    3.0 * std::f64::consts::PI / 180.0,
];

/// The same about a pulsed joint's own pulse fit. Tighter: the fit over all
/// sightings should correct the pulse fit's bias (the other joints' errors
/// at its pose, a few per cent), not let a joint that moves the ball little
/// (the wrist, 2 cm per radian) absorb what the model gets wrong elsewhere;
/// left at 30 % it drifted the wrist's rates 20 % off on one twin.
const PULSED_SD: [f64; 4] = [
    PULSED_RATE_SD,
    PULSED_RATE_SD,
    40.0,
    1.5 * std::f64::consts::PI / 180.0,
];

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::marker_plan::marker_plan;
    use crate::cell::marker_plan::tests::shipped;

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
