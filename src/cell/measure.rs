//! Measurements on the arm: the repeatability test (the SIFT paper's Table 3:
//! from home to a target, measure where the tip got to, return, repeat) and
//! the motor calibration (each joint's rate per direction, start lag and
//! backlash, from timed pulses and measured joint angles).
//!
//! Both drive the arm through [`ArmDriver`] with plans from the motor model,
//! and measure through a probe trait: in simulation the probe asks the
//! simulated device (`SIM POSE`); on a real cell it is a camera-observed
//! marker or the operator.

use nalgebra::Point3;
use serde::Serialize;

use super::gate::{Belief, GateError, LegError, MotionGate};
use super::ports::{ArmDriver, Eyes, EyesError};
use super::servo::{
    DriveEstimatedError, MarkerOutcome, correct_by_markers, drive_estimated, pose_distance,
    record_pose,
};
use crate::arm::estimate::{EstimateError, PoseEstimate, Prior, TRAVEL_SD};
use crate::arm::motion::{
    JointState, JointTracker, MotionError, MotorCommand, MotorModel, PlanMode,
};
use crate::arm::{ArmModel, IkError, Joints, MOTORS};
use crate::config::{CellConfig, MotorModelConfig, MotorRate};
use crate::link::client::LinkError;

/// Measures where the gripper tip is (table frame, cm).
pub trait TipProbe {
    /// The tip now; `planned` is the pose the arm was sent to (a camera
    /// looks for the marker where that pose puts it).
    fn tip_cm(&mut self, planned: &Joints) -> Result<[f64; 3], ProbeError>;
}

/// Measures the arm's joint angles (rad; gripper cm).
pub trait JointProbe {
    /// Joint `i` now; `guess` is where dead reckoning puts the whole arm
    /// (a camera fits joint `i` with the others held at their guesses).
    fn joint(&mut self, i: usize, guess: &Joints) -> Result<f64, ProbeError>;
    /// Whether joint `i` can be measured at all (a marker on the hand does
    /// not see the fingers open).
    fn measures(&self, _i: usize) -> bool {
        true
    }
    /// The pixel the last [`JointProbe::joint`] saw, for a camera probe.
    fn last_px(&self) -> Option<[f64; 2]> {
        None
    }
    /// Correct the pose estimate by what the last [`JointProbe::joint`]
    /// measured (joint `i` at `value`). By default the probe read the joint
    /// itself, to [`JOINT_READING_SD`] (the simulator's `SIM POSE`); a
    /// camera probe states what it saw instead, the ray through the ball.
    fn correct(&self, i: usize, value: f64, est: &mut PoseEstimate) -> MarkerOutcome {
        let sd = if i < 4 {
            JOINT_READING_SD[0]
        } else {
            JOINT_READING_SD[1]
        };
        correct_by_reading(est, i, value, sd)
    }
    /// Refine `fits` from the whole record of the calibration (what ran and
    /// what was seen, in order, from `start`); `prior` holds the pulse fits
    /// of the motors pulsed so far (`measured`) and nominal values for the
    /// others. `None` when this probe has nothing to add.
    fn refine(
        &mut self,
        _start: &Joints,
        _record: &[CalEvent],
        _base: &MotorModelConfig,
        _prior: &[MotorFit; MOTORS],
        _fits: &mut [MotorFit; MOTORS],
    ) -> Option<Refinement> {
        None
    }
}

/// How exactly a probe that reads the joints themselves reads them (sd):
/// rotary joints (rad), the gripper (cm). `SIM POSE` reports millidegrees
/// and micrometres; these are a little wider, to keep the filter well
/// conditioned.
pub const JOINT_READING_SD: [f64; 2] = [1e-4, 1e-3];

/// Correct `est` by a direct reading of joint `i`. A reading the estimate
/// refuses as too far from its prediction is taken after the estimate is
/// widened ([`Prior::relocate`]): such a probe is trusted over the motors.
pub fn correct_by_reading(est: &mut PoseEstimate, i: usize, value: f64, sd: f64) -> MarkerOutcome {
    let mut e = *est;
    let (got, widened) = match e.observe_joint(i, value, sd) {
        Err(EstimateError::Refused { .. }) => {
            e.widen(&Prior::relocate());
            (e.observe_joint(i, value, sd), true)
        }
        got => (got, false),
    };
    match got {
        Ok(update) => {
            *est = e;
            MarkerOutcome::Corrected {
                update,
                balls: 0,
                widened,
            }
        }
        Err(err) => MarkerOutcome::NotUsed {
            refused: widened,
            why: err.to_string(),
        },
    }
}

/// Share of a move's travel (sd) the motor model may get wrong for a motor
/// the calibration has not measured yet: the nominal rates' own prior (30 %,
/// as the marker probe's refinement assumes about nominal) ...
pub const NOMINAL_RATE_SD: f64 = 0.3;

/// ... and for one its pulses have measured but no refinement over the
/// whole record has refit (the pulse fits carry the other joints' errors,
/// a few per cent).
pub const PULSED_RATE_SD: f64 = 0.08;

/// One step of the calibration's record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CalEvent {
    /// a MOVE as the device reports it ran (signed ms per motor)
    Ran(MotorCommand),
    /// the marker seen at this pixel
    Seen([f64; 2]),
}

/// What a refinement over the whole record did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Refinement {
    pub sightings: usize,
    /// RMS distance (px) between the seen marker and where the refined
    /// model puts it, replaying the record from home
    pub rms_px: f64,
    /// the pose estimate at the end of the record: the record filtered
    /// again from home with the refined model, as the cell's own estimate
    /// would have it ([`crate::arm::estimate`])
    #[serde(skip)]
    pub end: Option<PoseEstimate>,
}

/// Replay a record with a motor model from `start`, calling `seen` with
/// the dead-reckoned joints at each sighting, `drift[k]` (rad per rotary
/// joint) added to the joints after the record's event `k` (none where
/// `drift` is shorter): what each
/// move really ran beyond what the model says.
pub fn replay_drifting(
    model: &MotorModel,
    start: &Joints,
    record: &[CalEvent],
    drift: &[[f64; 4]],
    mut seen: impl FnMut(&Joints, [f64; 2]),
) -> JointState {
    let tracker = JointTracker::new(model.clone());
    let mut state = JointState::at(*start);
    for (k, e) in record.iter().enumerate() {
        match e {
            CalEvent::Ran(cmd) => {
                state = tracker.apply(&state, cmd);
                if let Some(d) = drift.get(k) {
                    let mut a = state.joints.to_array();
                    for (v, dv) in a.iter_mut().zip(d) {
                        *v += dv;
                    }
                    state.joints = Joints::from_array(a);
                }
            }
            CalEvent::Seen(px) => seen(&state.joints, *px),
        }
    }
    state
}

impl<T: TipProbe + ?Sized> TipProbe for Box<T> {
    fn tip_cm(&mut self, planned: &Joints) -> Result<[f64; 3], ProbeError> {
        (**self).tip_cm(planned)
    }
}

impl<T: JointProbe + ?Sized> JointProbe for Box<T> {
    fn joint(&mut self, i: usize, guess: &Joints) -> Result<f64, ProbeError> {
        (**self).joint(i, guess)
    }
    fn measures(&self, i: usize) -> bool {
        (**self).measures(i)
    }
    fn last_px(&self) -> Option<[f64; 2]> {
        (**self).last_px()
    }
    fn correct(&self, i: usize, value: f64, est: &mut PoseEstimate) -> MarkerOutcome {
        (**self).correct(i, value, est)
    }
    fn refine(
        &mut self,
        start: &Joints,
        record: &[CalEvent],
        base: &MotorModelConfig,
        prior: &[MotorFit; MOTORS],
        fits: &mut [MotorFit; MOTORS],
    ) -> Option<Refinement> {
        (**self).refine(start, record, base, prior, fits)
    }
}

/// Why a probe could not measure the arm, each with what to check.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    /// The camera gave no usable picture.
    #[error("measuring the arm: {0}")]
    Eyes(EyesError),
    /// The closed loop's look at the markers failed.
    #[error("measuring the arm: the camera's correction: {0}")]
    Correction(EyesError),
    /// The ball is not in the picture.
    #[error(
        "measuring the arm: the {what} is not in the picture (looked first within {search_px:.0} px of where the model puts it, table ({:.1}, {:.1}, {:.1}) cm): check [marker] {key} and that the camera sees the gripper",
        expect_cm[0], expect_cm[1], expect_cm[2]
    )]
    NotSeen {
        /// "gripper marker" or "finger marker"
        what: &'static str,
        /// the `[marker]` key of its colour
        key: &'static str,
        search_px: f64,
        expect_cm: [f64; 3],
    },
    /// The gripper's opening needs the finger marker.
    #[error(
        "measuring the arm: the gripper marker cannot measure the {joint} (no [marker] finger_colour)"
    )]
    NoFingerMarker { joint: &'static str },
    /// No value of the joint puts the marker in the camera's view.
    #[error("measuring the arm: no {joint} value puts the marker in front of the camera")]
    OutOfView { joint: &'static str },
    /// The ball is too far from anywhere the joint can put it.
    #[error(
        "measuring the arm: the marker seen at ({:.1}, {:.1}) px is {residual_px:.1} px from anywhere the {joint} can put it (at most {limit_px}): the other joints are far from where dead reckoning puts them, or the blob is not the marker",
        seen_px[0], seen_px[1]
    )]
    FarFromModel {
        joint: &'static str,
        seen_px: [f64; 2],
        residual_px: f64,
        limit_px: f64,
    },
    /// The marker's ray misses the plane it must be in.
    #[error(
        "measuring the arm: the marker's pixel ({:.1}, {:.1}) does not meet the plane {height_cm:.1} cm above the table",
        seen_px[0], seen_px[1]
    )]
    OffPlane { seen_px: [f64; 2], height_cm: f64 },
    /// SIMULATOR ONLY: the twin's `SIM POSE` failed.
    #[error("measuring the arm: SIM POSE: {0}")]
    SimPose(LinkError),
    /// A motor index that is not on the arm.
    #[error("measuring the arm: there is no motor {0}")]
    NoMotor(usize),
    /// This probe measures tip positions, not joint angles.
    #[error(
        "measuring the arm: {probe} measures tip positions, not joint angles: use --probe marker"
    )]
    NoJointAngles { probe: &'static str },
    /// The operator's answer is not a position.
    #[error("measuring the arm: `{answer}` is not `x,y` in cm")]
    BadAnswer { answer: String },
    /// The terminal could not be read or written.
    #[error("measuring the arm: the terminal: {0}")]
    Terminal(std::io::Error),
}

#[derive(Debug, thiserror::Error)]
pub enum MeasureError {
    #[error("target ({x_cm:.1}, {y_cm:.1}, {z_cm:.1}) cm: {source}")]
    Target {
        x_cm: f64,
        y_cm: f64,
        z_cm: f64,
        #[source]
        source: IkError,
    },
    #[error(transparent)]
    Motion(#[from] MotionError),
    /// The motion gate refused a MOVE, or the MOVE it sent failed.
    #[error(transparent)]
    Gate(#[from] GateError),
    #[error(transparent)]
    Probe(#[from] ProbeError),
    #[error("{joint}: calibration pulse moved {moved_deg:.2} deg, too little to measure")]
    NoMotion { joint: &'static str, moved_deg: f64 },
    #[error(transparent)]
    Path(#[from] crate::arm::path::PathError),
    #[error("motor calibration by the marker: {0}")]
    NoPose(String),
}

impl From<LegError> for MeasureError {
    fn from(e: LegError) -> Self {
        match e {
            LegError::Motion(e) => MeasureError::Motion(e),
            LegError::Gate(e) => MeasureError::Gate(e),
        }
    }
}

/// Result of the repeatability test.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Repeatability {
    pub target_cm: [f64; 2],
    pub iterations: usize,
    /// achieved tip positions (table cm)
    pub achieved_cm: Vec<[f64; 3]>,
    /// Euclidean error in the table plane per iteration (cm)
    pub errors_cm: Vec<f64>,
    pub mean_error_cm: f64,
    pub max_error_cm: f64,
}

/// Drive a plan from the dead-reckoned state to a target, updating the state
/// from what the device reports it ran.
/// The move is split into legs that keep the fingertips off the table
/// ([`crate::arm::path::legs`]).
pub fn drive_to<D: ArmDriver>(
    driver: &mut D,
    arm: &ArmModel,
    motors: &MotorModel,
    state: &mut JointState,
    target: &Joints,
    mode: PlanMode,
) -> Result<Vec<MotorCommand>, MeasureError> {
    let legs = crate::arm::path::legs(arm, motors, state, target, mode)?;
    let gate = MotionGate::new(arm.clone(), motors.cfg.max_move_ms);
    let mut belief = DeadReckoning {
        state,
        tracker: JointTracker::new(motors.clone()),
    };
    Ok(gate.drive_legs(driver, &mut belief, &legs, mode)?)
}

/// Dead reckoning as the gate's belief: each MOVE the device ran advances
/// the joints by the motor model.
struct DeadReckoning<'a> {
    state: &'a mut JointState,
    tracker: JointTracker,
}

impl Belief for DeadReckoning<'_> {
    fn state(&self) -> &JointState {
        self.state
    }
    fn motors(&self) -> MotorModel {
        self.tracker.model.clone()
    }
    fn ran(&mut self, ran: &MotorCommand) {
        *self.state = self.tracker.apply(self.state, ran);
    }
}

/// What the repeatability test does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RepeatSpec {
    /// target in the table plane (cm); the SIFT paper's is (13, 10)
    pub target_cm: [f64; 2],
    /// tip height above the table (cm)
    pub z_cm: f64,
    /// the SIFT paper made 12
    pub iterations: usize,
}

/// The repeatability test: `iterations` times from home to the target (tip
/// `z_cm` above the table, straight down), measure, return home.
pub fn repeatability<D: ArmDriver, P: TipProbe>(
    cfg: &CellConfig,
    motors: &MotorModel,
    driver: &mut D,
    probe: &mut P,
    spec: RepeatSpec,
    mut progress: impl FnMut(usize, f64),
) -> Result<Repeatability, MeasureError> {
    let model = ArmModel::from_config(cfg);
    let target = repeat_target(cfg, &model, &spec)?;
    let mut state = JointState::at(cfg.home);
    let mut achieved = Vec::new();
    let mut errors = Vec::new();
    for i in 0..spec.iterations {
        drive_to(
            driver,
            &model,
            motors,
            &mut state,
            &target,
            PlanMode::Concurrent,
        )?;
        let t = probe.tip_cm(&target)?;
        let e = (t[0] - spec.target_cm[0]).hypot(t[1] - spec.target_cm[1]);
        achieved.push(t);
        errors.push(e);
        progress(i + 1, e);
        drive_to(
            driver,
            &model,
            motors,
            &mut state,
            &cfg.home,
            PlanMode::Concurrent,
        )?;
    }
    Ok(summarize_repeat(spec, achieved, errors))
}

/// The correction of [`repeatability_closed_loop`]: the camera's look at
/// the markers on the way to the target.
pub struct ClosedLoop<'a, E: Eyes + ?Sized> {
    pub eyes: &'a mut E,
    /// corrections at the target after the first move (the cell's
    /// `marker.servo_steps`)
    pub steps: u32,
    /// stop correcting when the estimated tip is this close (cm)
    pub tolerance_cm: f64,
    /// a pose where the camera sees both balls (the gripper's pose of the
    /// marker calibration), visited on the way to each move: there the
    /// whole pose is observed, the pitch included, which one ball at the
    /// target may leave free
    pub reference: Option<Joints>,
}

/// The repeatability test with the camera's correction on the way: from
/// home to the target, where the markers' look corrects the pose estimate
/// ([`crate::arm::estimate`]) and the arm moves again from it until the
/// estimated tip is within the tolerance (at most `steps` corrections);
/// then the probe measures, and the arm returns home. The estimate carries
/// from move to move: home is confirmed once, at the start. A look that
/// sees no marker leaves that move open loop.
pub fn repeatability_closed_loop<D: ArmDriver, P: TipProbe, E: Eyes + ?Sized>(
    cfg: &CellConfig,
    motors: &MotorModel,
    driver: &mut D,
    probe: &mut P,
    look: ClosedLoop<'_, E>,
    spec: RepeatSpec,
    mut progress: impl FnMut(usize, f64),
) -> Result<Repeatability, MeasureError> {
    let model = ArmModel::from_config(cfg);
    let target = repeat_target(cfg, &model, &spec)?;
    let mut est = PoseEstimate::new(JointState::at(cfg.home), &Prior::at_home(), cfg.limits);
    let mode = PlanMode::Concurrent;
    let drive = |driver: &mut D, est: &mut PoseEstimate, to: &Joints| {
        drive_estimated(driver, &model, motors, est, to, mode).map_err(|e| match e {
            DriveEstimatedError::Path(e) => MeasureError::Path(e),
            DriveEstimatedError::Leg(e) => e.into(),
        })
    };
    let ClosedLoop {
        eyes,
        steps,
        tolerance_cm,
        reference,
    } = look;
    let mut achieved = Vec::new();
    let mut errors = Vec::new();
    for i in 0..spec.iterations {
        if let Some(r) = &reference {
            drive(driver, &mut est, r)?;
            let outcome = correct_by_markers(eyes, &model, &cfg.marker, &mut est)
                .map_err(ProbeError::Correction)?;
            tracing::debug!(
                move_ = i + 1,
                ?outcome,
                "closed loop: at the reference pose"
            );
        }
        drive(driver, &mut est, &target)?;
        for step in 0..=steps {
            let outcome = correct_by_markers(eyes, &model, &cfg.marker, &mut est)
                .map_err(ProbeError::Correction)?;
            if !matches!(outcome, MarkerOutcome::Corrected { .. }) {
                tracing::warn!(move_ = i + 1, step, ?outcome, "this move runs open loop");
                break;
            }
            let (d, _) = pose_distance(&model, cfg.geometry.gripper_cm, &est.joints(), &target);
            tracing::debug!(
                move_ = i + 1,
                step,
                ?outcome,
                dist = d,
                "closed loop: corrected"
            );
            if d <= tolerance_cm || step == steps {
                break;
            }
            drive(driver, &mut est, &target)?;
        }
        let t = probe.tip_cm(&target)?;
        let e = (t[0] - spec.target_cm[0]).hypot(t[1] - spec.target_cm[1]);
        achieved.push(t);
        errors.push(e);
        progress(i + 1, e);
        drive(driver, &mut est, &cfg.home)?;
    }
    Ok(summarize_repeat(spec, achieved, errors))
}

/// The joints of the repeatability target: the tip `z_cm` above
/// `target_cm`, at the preferred pitch, the gripper as at home.
fn repeat_target(
    cfg: &CellConfig,
    model: &ArmModel,
    spec: &RepeatSpec,
) -> Result<Joints, MeasureError> {
    let p = Point3::new(spec.target_cm[0], spec.target_cm[1], spec.z_cm);
    let sol = model
        .ik_table(p, cfg.grasp.pitch_preferred_rad)
        .map_err(|source| MeasureError::Target {
            x_cm: p.x,
            y_cm: p.y,
            z_cm: p.z,
            source,
        })?;
    Ok(Joints {
        gripper_cm: cfg.home.gripper_cm,
        ..sol.joints
    })
}

fn summarize_repeat(spec: RepeatSpec, achieved: Vec<[f64; 3]>, errors: Vec<f64>) -> Repeatability {
    let n = errors.len().max(1) as f64;
    Repeatability {
        target_cm: spec.target_cm,
        iterations: spec.iterations,
        mean_error_cm: errors.iter().sum::<f64>() / n,
        max_error_cm: errors.iter().cloned().fold(0.0, f64::max),
        achieved_cm: achieved,
        errors_cm: errors,
    }
}

/// Measured timing of one motor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MotorFit {
    /// rad/s (cm/s for the gripper) running +
    pub up_per_s: f64,
    /// rad/s (cm/s) running -
    pub down_per_s: f64,
    /// ms of on-time before motion starts, per direction
    pub lag_up_ms: f64,
    pub lag_down_ms: f64,
    /// travel lost on reversal (rad or cm)
    pub backlash: f64,
    /// false: the probe cannot measure this motor and these are the
    /// nominal values, kept
    pub measured: bool,
}

/// Result of the motor calibration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotorCalibration {
    pub fits: [MotorFit; MOTORS],
    /// a single start lag for the model: the mean over the measured motors
    /// and directions
    pub start_lag_ms: f64,
    /// the probe's refinement over the whole record, if it made one
    pub refinement: Option<Refinement>,
    /// the pose estimate when the calibration had driven the arm home
    /// again (`None` where no calibration ran)
    #[serde(skip)]
    pub ended: Option<PoseEstimate>,
}

impl MotorCalibration {
    /// The motor model config with the measured values (motors that were
    /// not measured keep the base's).
    pub fn apply(&self, base: &MotorModelConfig) -> MotorModelConfig {
        let mut m = *base;
        for i in 0..MOTORS {
            if !self.fits[i].measured {
                continue;
            }
            m.rates[i] = MotorRate {
                up_per_s: self.fits[i].up_per_s,
                down_per_s: self.fits[i].down_per_s,
                backlash: if i < 4 { self.fits[i].backlash } else { 0.0 },
                lag_ms: (self.fits[i].lag_up_ms + self.fits[i].lag_down_ms) / 2.0,
            };
        }
        m.start_lag_ms = self.start_lag_ms;
        m
    }
}

/// Where the motor calibration with `SIM POSE` runs its pulses: upper arm
/// up, forearm up, wrist bent down 40 deg (room both ways for every joint,
/// far from the table).
pub const CALIBRATION_POSE: Joints = Joints {
    base_rad: 0.0,
    shoulder_rad: std::f64::consts::FRAC_PI_2,
    elbow_rad: 0.0,
    wrist_rad: -40.0 * std::f64::consts::PI / 180.0,
    gripper_cm: 2.0,
};

/// Where and how far the calibration pulses run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CalibrationPlan {
    /// per motor: the pose its pulses start from
    pub poses: [Joints; MOTORS],
    /// per motor: take-up, short and long travel (rad; gripper cm)
    pub travel: [[f64; 3]; MOTORS],
    /// how many times each motor's pulses run (both directions and back to
    /// the start each time): a probe whose sightings scatter with the
    /// motors' move-to-move noise averages it down
    pub repeats: usize,
}

impl CalibrationPlan {
    /// Pulses from `poses`: take-up beyond twice the nominal backlash,
    /// short 4 deg, long `long_deg` per rotary joint (30 with `SIM POSE`,
    /// which measures anywhere).
    pub fn new(poses: [Joints; MOTORS], long_deg: [f64; 4], nominal: &MotorModelConfig) -> Self {
        let d = std::f64::consts::PI / 180.0;
        let mut travel = [[0.3, 0.4, 1.2]; MOTORS];
        for (i, t) in travel.iter_mut().enumerate().take(4) {
            *t = [
                2.0 * nominal.rates[i].backlash + 2.0 * d,
                4.0 * d,
                long_deg[i] * d,
            ];
        }
        CalibrationPlan {
            poses,
            travel,
            repeats: 1,
        }
    }

    /// The plan for `SIM POSE`: every motor from [`CALIBRATION_POSE`].
    pub fn raised(nominal: &MotorModelConfig) -> Self {
        CalibrationPlan::new([CALIBRATION_POSE; MOTORS], [30.0; 4], nominal)
    }

    /// How far joint `i` goes from the pose during its pulses (below, above;
    /// nominal travel): the + pulses run first, so it reaches take-up +
    /// short + long above, and long below after the - pulses.
    pub fn excursion(&self, i: usize) -> (f64, f64) {
        let [t, s, l] = self.travel[i];
        (-l, t + s + l)
    }

    /// Pulse lengths (ms) for motor `i` running `dir` (+1 / -1), from the
    /// nominal model, so that each direction travels about the same.
    pub fn pulses_ms(&self, i: usize, dir: i32, nominal: &MotorModelConfig) -> [i32; 3] {
        let r = if dir > 0 {
            nominal.rates[i].up_per_s
        } else {
            nominal.rates[i].down_per_s
        };
        self.travel[i].map(|t| (nominal.rates[i].lag_ms + t / r * 1000.0).round() as i32)
    }
}

/// The model dead reckoning uses during the calibration: what has been
/// measured so far, and once a probe has refined, its refit of the motors
/// not yet pulsed too.
pub(crate) fn tracking_model(
    fits: &[MotorFit; MOTORS],
    refined: bool,
    nominal: &MotorModel,
) -> MotorModel {
    let mut f = *fits;
    if refined {
        for m in f.iter_mut().take(4) {
            m.measured = true;
        }
    }
    let so_far = MotorCalibration {
        fits: f,
        start_lag_ms: nominal.cfg.start_lag_ms,
        refinement: None,
        ended: None,
    };
    MotorModel::new(so_far.apply(&nominal.cfg), nominal.limits)
}

/// Runs pulses on one motor and measures the joint after each.
struct Pulser<'a, D, P> {
    driver: &'a mut D,
    arm: &'a ArmModel,
    gate: MotionGate,
    probe: &'a mut P,
    /// the arm's pose estimate, the filter `pick` keeps
    /// ([`crate::arm::estimate`]): every MOVE the device ran is predicted
    /// with `model`, every sighting corrects it
    est: PoseEstimate,
    /// the motor model so far ([`tracking_model`])
    model: MotorModel,
    /// the joint being pulsed, and the others as the estimate had them at
    /// its first sighting at this pose: the probe's guesses hold them
    /// there, so that a camera probe's first sighting anchors the rest
    held: Option<(usize, Joints)>,
    /// each joint's last measurement as the probe made it: the pulse fits
    /// are differences of these raw sightings, not of the estimate (whose
    /// prediction is the model being measured)
    raw: [f64; MOTORS],
    /// everything that ran and was seen, in order
    log: Vec<CalEvent>,
}

/// The share of a move's travel each motor's model may get wrong, from
/// what has been measured of it ([`NOMINAL_RATE_SD`], [`PULSED_RATE_SD`],
/// [`TRAVEL_SD`] once refined over the whole record).
fn travel_sd(fits: &[MotorFit; MOTORS], refined: bool) -> [f64; MOTORS] {
    std::array::from_fn(|i| match (fits[i].measured, refined && i < 4) {
        (_, true) => TRAVEL_SD,
        (true, false) => PULSED_RATE_SD,
        (false, false) => NOMINAL_RATE_SD,
    })
}

impl<D: ArmDriver, P: JointProbe> Pulser<'_, D, P> {
    /// Predict with what has been measured so far.
    fn use_model(&mut self, fits: &[MotorFit; MOTORS], refined: bool, nominal: &MotorModel) {
        self.model = tracking_model(fits, refined, nominal);
        self.est.travel_sd = travel_sd(fits, refined);
    }

    /// Where the probe is told the arm is, to measure joint `i`.
    fn guess(&mut self, i: usize) -> Joints {
        let now = self.est.joints();
        let others = match self.held {
            Some((k, j)) if k == i => j,
            _ => {
                self.held = Some((i, now));
                now
            }
        };
        let mut a = others.to_array();
        a[i] = now.to_array()[i];
        Joints::from_array(a)
    }

    fn measure(&mut self, i: usize) -> Result<f64, MeasureError> {
        let guess = self.guess(i);
        let v = self.probe.joint(i, &guess)?;
        if let Some(px) = self.probe.last_px() {
            self.log.push(CalEvent::Seen(px));
        }
        let outcome = self.probe.correct(i, v, &mut self.est);
        record_pose(&self.est, "probe");
        match outcome {
            // before the motors are measured, a long move's prediction can
            // be far off: not a fault
            MarkerOutcome::Corrected { widened: true, .. } => tracing::info!(
                joint = crate::config::MOTOR_NAMES[i],
                "motor calibration: the sighting contradicted the pose estimate; found again from it"
            ),
            MarkerOutcome::Corrected { .. } => {}
            other => tracing::warn!(
                joint = crate::config::MOTOR_NAMES[i],
                ?other,
                "motor calibration: the sighting left the pose estimate as predicted"
            ),
        }
        self.raw[i] = v;
        Ok(v)
    }

    fn run(&mut self, cmd: &MotorCommand) -> Result<MotorCommand, MeasureError> {
        let ran = self
            .gate
            .run(self.driver, Some(&self.est.state), &self.model, cmd)?;
        self.est.predict(&self.model, &ran);
        record_pose(&self.est, "move");
        self.log.push(CalEvent::Ran(ran));
        Ok(ran)
    }

    /// Drive from the estimate to `to`, the fingertips kept off the table.
    fn drive(&mut self, to: &Joints) -> Result<(), MeasureError> {
        let ran = drive_estimated(
            self.driver,
            self.arm,
            &self.model,
            &mut self.est,
            to,
            PlanMode::Concurrent,
        )
        .map_err(|e| match e {
            DriveEstimatedError::Path(e) => MeasureError::Path(e),
            DriveEstimatedError::Leg(e) => e.into(),
        })?;
        self.log.extend(ran.into_iter().map(CalEvent::Ran));
        self.held = None;
        Ok(())
    }

    /// Run `ms` on motor `i`; the signed travel measured.
    fn pulse(&mut self, i: usize, ms: i32) -> Result<f64, MeasureError> {
        let before = self.raw[i];
        let mut cmd = [0; MOTORS];
        cmd[i] = ms;
        self.run(&cmd)?;
        Ok(self.measure(i)? - before)
    }
}

/// How well the arm's pose is known at home before a motor calibration:
/// as the operator confirms it ([`Prior::at_home`]), with the rate factor
/// held at one (the rates themselves are what is measured).
pub fn calibration_prior() -> Prior {
    Prior {
        rate_sd: 0.0,
        ..Prior::at_home()
    }
}

/// Calibrate every motor the probe can measure: for each direction, a
/// take-up pulse, then a short and a long pulse give rate (difference of
/// travel over difference of time) and lag (time axis intercept); a reversal
/// after the long pulse, compared with the travel the fitted rate and lag
/// predict, gives the backlash. All this runs `plan.repeats` rounds, back
/// to the start after each, and the rounds are averaged. The arm starts at
/// home, goes to each motor's pose in the plan (with what has been measured
/// so far), is returned there after its pulses and ends at home again
/// (driven there with the measured model).
pub fn calibrate_motors<D: ArmDriver, P: JointProbe>(
    driver: &mut D,
    probe: &mut P,
    arm: &ArmModel,
    nominal_model: &MotorModel,
    home: &Joints,
    plan: &CalibrationPlan,
    mut progress: impl FnMut(&str),
) -> Result<MotorCalibration, MeasureError> {
    let nominal = &nominal_model.cfg;
    let names = crate::config::MOTOR_NAMES;
    let mut fits = [0; MOTORS].map(|_| MotorFit {
        up_per_s: 0.0,
        down_per_s: 0.0,
        lag_up_ms: 0.0,
        lag_down_ms: 0.0,
        backlash: 0.0,
        measured: false,
    });
    for (i, r) in nominal.rates.iter().enumerate() {
        fits[i] = MotorFit {
            up_per_s: r.up_per_s,
            down_per_s: r.down_per_s,
            lag_up_ms: r.lag_ms,
            lag_down_ms: r.lag_ms,
            backlash: r.backlash,
            measured: false,
        };
    }
    // the pulse fits as they are made (nominal until then): the priors of a
    // probe's refinement
    let mut pulsed = fits;
    let mut p = Pulser {
        driver,
        arm,
        gate: MotionGate::new(arm.clone(), nominal_model.cfg.max_move_ms),
        probe,
        est: PoseEstimate::new(
            JointState::at(*home),
            &calibration_prior(),
            nominal_model.limits,
        ),
        model: nominal_model.clone(),
        held: None,
        raw: home.to_array(),
        log: Vec::new(),
    };
    let mut refined = false;
    p.use_model(&fits, refined, nominal_model);
    for i in 0..MOTORS {
        if !p.probe.measures(i) {
            progress(&format!("{} (not measurable: nominal kept)", names[i]));
            continue;
        }
        progress(names[i]);
        // to this motor's pose with what has been measured so far
        if i == 0 || plan.poses[i] != plan.poses[i - 1] {
            p.drive(&plan.poses[i])?;
        }
        let start = p.measure(i)?;
        // per direction: the rate and lag of each repetition, and the
        // reversal pulses (travel seen, direction run)
        let mut rates: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
        let mut lags: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
        let mut backlash = Vec::new();
        let mut longs = [0i32; 2];
        let mut fit = fits[i];
        for _ in 0..plan.repeats.max(1) {
            for (k, dir) in [1i32, -1].into_iter().enumerate() {
                let [take_up, short, long] = plan.pulses_ms(i, dir, nominal);
                // the reversal pulse after the long one runs the other way
                let rev = plan.pulses_ms(i, -dir, nominal)[2];
                longs[1 - k] = rev;
                // take up backlash in this direction
                p.pulse(i, dir * take_up)?;
                let d1 = p.pulse(i, dir * short)?.abs();
                let d2 = p.pulse(i, dir * long)?.abs();
                let [_, t_short, t_long] = plan.travel[i];
                if d2 < 0.25 * t_long {
                    return Err(MeasureError::NoMotion {
                        joint: names[i],
                        moved_deg: if i < 4 { d2.to_degrees() } else { d2 },
                    });
                }
                let nominal_rate = if dir > 0 {
                    nominal.rates[i].up_per_s
                } else {
                    nominal.rates[i].down_per_s
                };
                // A camera that sees this joint poorly may not tell the two
                // pulses apart: start from the nominal rate (its refinement
                // fits every sighting at once).
                let r = if d2 - d1 > 0.25 * (t_long - t_short) {
                    (d2 - d1) / ((long - short) as f64 / 1000.0)
                } else {
                    nominal_rate
                };
                rates[k].push(r);
                lags[k].push((short as f64 - d1 / r * 1000.0).max(0.0));
                // reverse: the first pulse the other way loses the backlash
                let back = p.pulse(i, -dir * rev)?.abs();
                backlash.push((back, -dir));
            }
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
            let rate = [mean(&rates[0]), mean(&rates[1])];
            let lag = [mean(&lags[0]), mean(&lags[1])];
            // Each reversal pulse ran the *other* direction, whose rate and
            // lag we now know: predicted travel minus measured is the
            // backlash.
            let mut bl = 0.0;
            for (back, dir) in &backlash {
                let k = if *dir > 0 { 0 } else { 1 };
                let predicted = rate[k] * (longs[k] as f64 - lag[k]).max(0.0) / 1000.0;
                bl += (predicted - back).max(0.0);
            }
            bl /= backlash.len() as f64;
            fit = MotorFit {
                up_per_s: rate[0],
                down_per_s: rate[1],
                lag_up_ms: lag[0],
                lag_down_ms: lag[1],
                backlash: bl,
                measured: true,
            };
            // the estimate predicts the return with the model it runs by
            let mut so_far = fits;
            so_far[i] = fit;
            p.use_model(&so_far, refined, nominal_model);
            // Return the joint to where it started with the fitted model
            // (the last pulse ran +, so a move back - pays the backlash).
            let now = p.raw[i];
            let delta = start - now;
            let k = if delta > 0.0 { 0 } else { 1 };
            let mut ms = lag[k] + delta.abs() / rate[k] * 1000.0;
            if delta < 0.0 {
                ms += bl / rate[k] * 1000.0;
            }
            let ms = ms.round().min(10_000.0) as i32;
            if delta.abs() > 1e-4 && ms > 0 {
                let mut cmd = [0; MOTORS];
                cmd[i] = if delta > 0.0 { ms } else { -ms };
                p.run(&cmd)?;
                p.measure(i)?;
            }
        }
        fits[i] = fit;
        tracing::debug!(
            motor = names[i],
            up = fit.up_per_s,
            down = fit.down_per_s,
            lag_ms = fit.lag_up_ms,
            backlash = fit.backlash,
            "pulse fit"
        );
        // A camera probe refits the motors so far to all it has seen, and
        // its filter over the whole record with the refitted motors then
        // says where the arm is, so the next pose is reached closer to plan.
        // (It refits the motors not yet pulsed as well, from the moves to the
        // poses: left at nominal, their errors would be blamed on the others.)
        pulsed[i] = fits[i];
        if let Some(r) = p.probe.refine(home, &p.log, nominal, &pulsed, &mut fits) {
            refined = true;
            if let Some(end) = r.end {
                p.est = end;
            }
        }
        p.use_model(&fits, refined, nominal_model);
    }
    let refinement = p.probe.refine(home, &p.log, nominal, &pulsed, &mut fits);
    let lags: Vec<f64> = fits
        .iter()
        .filter(|f| f.measured)
        .flat_map(|f| [f.lag_up_ms, f.lag_down_ms])
        .collect();
    let mut cal = MotorCalibration {
        start_lag_ms: if lags.is_empty() {
            nominal.start_lag_ms
        } else {
            lags.iter().sum::<f64>() / lags.len() as f64
        },
        fits,
        refinement,
        ended: None,
    };
    // Home again with what was learnt, from the estimate (the final
    // refinement's filter over the record, if it made one).
    if let Some(end) = refinement.and_then(|r| r.end) {
        p.est = end;
    }
    p.model = MotorModel::new(cal.apply(nominal), nominal_model.limits);
    p.est.travel_sd = [TRAVEL_SD; MOTORS];
    p.drive(home)?;
    cal.ended = Some(p.est);
    Ok(cal)
}
