//! The closed loop on the arm's pose, shared by the pick cycle and the
//! closed-loop repeatability test: one picture of the markers corrects the
//! pose estimate ([`crate::arm::estimate`]), and moves are driven from the
//! estimate and predicted into it.

use super::gate::{Belief, LegError, MotionGate};
use super::ports::{ArmDriver, Eyes, EyesError};
use crate::arm::estimate::{BallRay, EstimateError, PoseEstimate, Prior, UpdateResult};
use crate::arm::motion::{JointState, MotorCommand, MotorModel, PlanMode};
use crate::arm::{ArmModel, Joints, path};
use crate::config::MarkerConfig;

/// A sighting kept after the estimate was widened must fit the balls to
/// their rays within this (cm, RMS); farther, it is taken for another blob.
pub const RELOCATE_RESIDUAL_CM: f64 = 0.3;

/// What one look at the markers did to the estimate.
#[derive(Debug, Clone, PartialEq)]
pub enum MarkerOutcome {
    /// corrected by `balls` balls (none: by a direct reading of a joint);
    /// `widened` when the sighting was first refused and the estimate then
    /// found again from it
    Corrected {
        update: UpdateResult,
        balls: usize,
        widened: bool,
    },
    /// no ball in the picture
    NotSeen,
    /// balls seen but not used, with why (no pose puts them on their rays)
    NotUsed { refused: bool, why: String },
}

/// Take one picture of the markers and correct `est` by it. A sighting
/// the estimate refuses as too far from its prediction may mean that the
/// estimate has diverged: it is widened ([`Prior::relocate`]) and the
/// sighting tried again, and kept only if the balls then fit their rays
/// within [`RELOCATE_RESIDUAL_CM`]. `est` is unchanged unless corrected.
pub fn correct_by_markers<E: Eyes + ?Sized>(
    eyes: &mut E,
    model: &ArmModel,
    mk: &MarkerConfig,
    est: &mut PoseEstimate,
) -> Result<MarkerOutcome, EyesError> {
    let j = est.joints();
    let expect = model.marker_table(&j, mk.offset_cm);
    let expect_finger = mk
        .finger
        .map(|f| model.finger_marker_table(&j, f.radius_cm));
    let look = eyes.find_markers(expect, expect_finger)?;
    let gball = |j: &Joints| model.marker_table(j, mk.offset_cm);
    let fr = mk.finger.map_or(0.0, |f| f.radius_cm);
    let fball = |j: &Joints| model.finger_marker_table(j, fr);
    let mut obs = Vec::new();
    if let Some(ray) = look.gripper {
        obs.push(BallRay { ray, ball: &gball });
    }
    if let (Some(ray), Some(_)) = (look.finger, mk.finger) {
        obs.push(BallRay { ray, ball: &fball });
    }
    if obs.is_empty() {
        return Ok(MarkerOutcome::NotSeen);
    }
    Ok(correct_by_rays(est, &obs))
}

/// Correct `est` by rays through balls seen in one picture, as
/// [`correct_by_markers`] does: refused against the prediction, the
/// estimate is widened and the rays tried again, kept only if the balls
/// then fit them within [`RELOCATE_RESIDUAL_CM`]. `est` is unchanged
/// unless corrected.
pub fn correct_by_rays(est: &mut PoseEstimate, obs: &[BallRay]) -> MarkerOutcome {
    let balls = obs.len();
    let mut e = *est;
    let outcome = match e.update(obs) {
        Ok(update) => MarkerOutcome::Corrected {
            update,
            balls,
            widened: false,
        },
        Err(EstimateError::Refused { .. }) => {
            e.widen(&Prior::relocate());
            match e.relocate(obs) {
                Ok(update) if update.residual_cm <= RELOCATE_RESIDUAL_CM => {
                    MarkerOutcome::Corrected {
                        update,
                        balls,
                        widened: true,
                    }
                }
                Ok(u) => MarkerOutcome::NotUsed {
                    refused: true,
                    why: format!(
                        "the balls stay {:.2} cm off their rays even with the estimate widened",
                        u.residual_cm
                    ),
                },
                Err(err) => MarkerOutcome::NotUsed {
                    refused: true,
                    why: err.to_string(),
                },
            }
        }
        Err(err) => MarkerOutcome::NotUsed {
            refused: false,
            why: err.to_string(),
        },
    };
    if matches!(outcome, MarkerOutcome::Corrected { .. }) {
        *est = e;
        record_pose(est, "markers");
    }
    outcome
}

/// The estimate to the flight recorder, if one runs; `why` it changed.
pub fn record_pose(est: &PoseEstimate, why: &str) {
    if crate::record::active() {
        crate::record::json(
            crate::record::Topic::Pose,
            &serde_json::json!({
                "why": why,
                "joints": est.joints().to_array(),
                "sd": est.sd(),
                "rate_factor": est.rate_factor,
            }),
        );
    }
}

/// The gripper's pitch may differ from the plan's by this much (rad) before
/// a correction is made for it alone: the grasp's angle tolerance is wider,
/// and with the fingers stopped on the table the pitch the plan asks for
/// may not be reachable at all.
pub const PITCH_TOLERANCE_RAD: f64 = 3.0 * std::f64::consts::PI / 180.0;

/// How far the arm at `at` is from `target` (cm): the tip's distance, or,
/// if the pitch is off by more than [`PITCH_TOLERANCE_RAD`], that error at
/// the fingers' length `finger_cm` if larger; and the tip's distance across
/// the table. A tip below the table (the grip presses the fingers onto it)
/// counts as on it: the table stops them.
pub fn pose_distance(model: &ArmModel, finger_cm: f64, at: &Joints, target: &Joints) -> (f64, f64) {
    let (mut t0, mut t1) = (model.tip_table(at), model.tip_table(target));
    t0.z = t0.z.max(0.0);
    t1.z = t1.z.max(0.0);
    let dp = (at.pitch_rad() - target.pitch_rad()).abs();
    let pitch = if dp > PITCH_TOLERANCE_RAD {
        dp * finger_cm
    } else {
        0.0
    };
    (
        (t0 - t1).norm().max(pitch),
        (t0.x - t1.x).hypot(t0.y - t1.y),
    )
}

/// Why a move driven from the estimate did not run.
#[derive(Debug, thiserror::Error)]
pub enum DriveEstimatedError {
    #[error(transparent)]
    Path(#[from] path::PathError),
    #[error(transparent)]
    Leg(#[from] LegError),
}

/// The pose estimate as the gate's belief: each MOVE the device ran is a
/// prediction (the tip stalls where it meets the table).
struct Estimated<'a> {
    est: &'a mut PoseEstimate,
    calibrated: &'a MotorModel,
    model: &'a ArmModel,
}

impl Belief for Estimated<'_> {
    fn state(&self) -> &JointState {
        &self.est.state
    }
    fn motors(&self) -> MotorModel {
        self.est.motors(self.calibrated)
    }
    fn ran(&mut self, ran: &MotorCommand) {
        self.est.predict_on_table(self.calibrated, ran, self.model);
        record_pose(self.est, "move");
    }
}

/// Drive from the estimate to `target` in legs that keep the fingertips
/// off the table (raising the shoulder first where the direct path would
/// touch it), predicting the estimate through every MOVE the device ran.
/// The moves run are returned.
pub fn drive_estimated<D: ArmDriver + ?Sized>(
    driver: &mut D,
    model: &ArmModel,
    calibrated: &MotorModel,
    est: &mut PoseEstimate,
    target: &Joints,
    mode: PlanMode,
) -> Result<Vec<MotorCommand>, DriveEstimatedError> {
    let motors = est.motors(calibrated);
    let raise = motors.limits.rotary_rad[1].max;
    let legs = path::legs_lifting_first(model, &motors, &est.state, target, mode, raise)?;
    let gate = MotionGate::new(model.clone(), motors.cfg.max_move_ms);
    let mut belief = Estimated {
        est,
        calibrated,
        model,
    };
    Ok(gate.drive_legs(driver, &mut belief, &legs, mode)?)
}
