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

use super::cycle::{ArmDriver, DriveError};
use crate::arm::motion::{JointState, JointTracker, MotionError, MotorModel, PlanMode};
use crate::arm::{ArmModel, IkError, Joints, MOTORS};
use crate::config::{CellConfig, MotorModelConfig, MotorRate};

/// Measures where the gripper tip is (table frame, cm).
pub trait TipProbe {
    fn tip_cm(&mut self) -> Result<[f64; 3], ProbeError>;
}

/// Measures the arm's joint angles (rad; gripper cm).
pub trait JointProbe {
    fn joints(&mut self) -> Result<Joints, ProbeError>;
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("measuring the arm: {0}")]
pub struct ProbeError(pub String);

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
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
    #[error(transparent)]
    Drive(#[from] DriveError),
    #[error(transparent)]
    Probe(#[from] ProbeError),
    #[error("{joint}: calibration pulse moved {moved_deg:.2} deg, too little to measure")]
    NoMotion { joint: &'static str, moved_deg: f64 },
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
pub fn drive_to<D: ArmDriver>(
    driver: &mut D,
    motors: &MotorModel,
    state: &mut JointState,
    target: &Joints,
    mode: PlanMode,
) -> Result<(), MeasureError> {
    let tracker = JointTracker::new(motors.clone());
    let plan = motors.plan(state, target, mode)?;
    for cmd in &plan.moves {
        let ran = driver.run_move(cmd)?;
        *state = tracker.apply(state, &ran);
    }
    Ok(())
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
    let RepeatSpec {
        target_cm,
        z_cm,
        iterations,
    } = spec;
    let model = ArmModel::from_config(cfg);
    let p = Point3::new(target_cm[0], target_cm[1], z_cm);
    let sol = model
        .ik_table(p, cfg.grasp.pitch_preferred_rad)
        .map_err(|source| MeasureError::Target {
            x_cm: p.x,
            y_cm: p.y,
            z_cm: p.z,
            source,
        })?;
    let target = Joints {
        gripper_cm: cfg.home.gripper_cm,
        ..sol.joints
    };
    let mut state = JointState::at(cfg.home);
    let mut achieved = Vec::new();
    let mut errors = Vec::new();
    for i in 0..iterations {
        drive_to(driver, motors, &mut state, &target, PlanMode::Concurrent)?;
        let t = probe.tip_cm()?;
        let e = (t[0] - target_cm[0]).hypot(t[1] - target_cm[1]);
        achieved.push(t);
        errors.push(e);
        progress(i + 1, e);
        drive_to(driver, motors, &mut state, &cfg.home, PlanMode::Concurrent)?;
    }
    let n = errors.len().max(1) as f64;
    Ok(Repeatability {
        target_cm,
        iterations,
        mean_error_cm: errors.iter().sum::<f64>() / n,
        max_error_cm: errors.iter().cloned().fold(0.0, f64::max),
        achieved_cm: achieved,
        errors_cm: errors,
    })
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
}

/// Result of the motor calibration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotorCalibration {
    pub fits: [MotorFit; MOTORS],
    /// a single start lag for the model: the mean over motors and directions
    pub start_lag_ms: f64,
}

impl MotorCalibration {
    /// The motor model config with the measured values.
    pub fn apply(&self, base: &MotorModelConfig) -> MotorModelConfig {
        let mut m = *base;
        for i in 0..MOTORS {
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

/// Where the motor calibration runs its pulses: upper arm up, forearm up,
/// wrist bent down 40 deg (room both ways for every joint, far from the table).
pub const CALIBRATION_POSE: Joints = Joints {
    base_rad: 0.0,
    shoulder_rad: std::f64::consts::FRAC_PI_2,
    elbow_rad: 0.0,
    wrist_rad: -40.0 * std::f64::consts::PI / 180.0,
    gripper_cm: 2.0,
};

/// Travel of the calibration pulses per motor (rad; gripper cm): take-up
/// (beyond twice the nominal backlash), short and long. From home every
/// joint has room for their sum both ways.
fn pulse_travel(i: usize, nominal: &MotorModelConfig) -> [f64; 3] {
    if i < 4 {
        let d = std::f64::consts::PI / 180.0;
        [2.0 * nominal.rates[i].backlash + 2.0 * d, 4.0 * d, 30.0 * d]
    } else {
        [0.3, 0.4, 1.2]
    }
}

/// Pulse lengths (ms) for motor `i` running `dir` (+1 / -1), from the
/// nominal model, so that each direction travels about the same.
pub fn pulses_ms(i: usize, dir: i32, nominal: &MotorModelConfig) -> [i32; 3] {
    let r = if dir > 0 {
        nominal.rates[i].up_per_s
    } else {
        nominal.rates[i].down_per_s
    };
    pulse_travel(i, nominal).map(|t| (nominal.rates[i].lag_ms + t / r * 1000.0).round() as i32)
}

fn pulse<D: ArmDriver, P: JointProbe>(
    driver: &mut D,
    probe: &mut P,
    i: usize,
    ms: i32,
) -> Result<f64, MeasureError> {
    let before = probe.joints()?.to_array()[i];
    let mut cmd = [0; MOTORS];
    cmd[i] = ms;
    driver.run_move(&cmd)?;
    let after = probe.joints()?.to_array()[i];
    Ok(after - before)
}

/// Calibrate every motor: for each direction, a take-up pulse, then a short
/// and a long pulse give rate (difference of travel over difference of time)
/// and lag (time axis intercept); a reversal after the long pulse, compared
/// with the travel the fitted rate and lag predict, gives the backlash. The
/// arm is returned to its start pose between joints and must start at home
/// (where every joint has room both ways).
pub fn calibrate_motors<D: ArmDriver, P: JointProbe>(
    driver: &mut D,
    probe: &mut P,
    nominal_model: &MotorModel,
    home: &Joints,
    mut progress: impl FnMut(&str),
) -> Result<MotorCalibration, MeasureError> {
    // Pulses run from a pose with the arm raised, so that no joint meets the
    // table or an end stop; the arm goes there and back with the nominal model.
    let mut state = JointState::at(*home);
    drive_to(
        driver,
        nominal_model,
        &mut state,
        &CALIBRATION_POSE,
        PlanMode::Concurrent,
    )?;
    let nominal = &nominal_model.cfg;
    let names = crate::config::MOTOR_NAMES;
    let mut fits = [MotorFit {
        up_per_s: 0.0,
        down_per_s: 0.0,
        lag_up_ms: 0.0,
        lag_down_ms: 0.0,
        backlash: 0.0,
    }; MOTORS];
    for i in 0..MOTORS {
        progress(names[i]);
        let mut rate = [0.0; 2];
        let mut lag = [0.0; 2];
        let mut backlash = Vec::new();
        let start = probe.joints()?.to_array()[i];
        let mut longs = [0i32; 2];
        for (k, dir) in [1i32, -1].into_iter().enumerate() {
            let [take_up, short, long] = pulses_ms(i, dir, nominal);
            // the reversal pulse after the long one runs the other way
            let rev = pulses_ms(i, -dir, nominal)[2];
            longs[1 - k] = rev;
            // take up backlash in this direction
            pulse(driver, probe, i, dir * take_up)?;
            let d1 = pulse(driver, probe, i, dir * short)?.abs();
            let d2 = pulse(driver, probe, i, dir * long)?.abs();
            if d2 - d1 <= 1e-6 {
                return Err(MeasureError::NoMotion {
                    joint: names[i],
                    moved_deg: if i < 4 { d2.to_degrees() } else { d2 },
                });
            }
            let r = (d2 - d1) / ((long - short) as f64 / 1000.0);
            rate[k] = r;
            lag[k] = (short as f64 - d1 / r * 1000.0).max(0.0);
            // reverse: the first pulse the other way loses the backlash
            let back = pulse(driver, probe, i, -dir * rev)?.abs();
            backlash.push((back, -dir));
        }
        // Each reversal pulse ran the *other* direction, whose rate and lag we
        // now know: predicted travel minus measured is the backlash.
        let mut bl = 0.0;
        for (back, dir) in &backlash {
            let k = if *dir > 0 { 0 } else { 1 };
            let predicted = rate[k] * (longs[k] as f64 - lag[k]).max(0.0) / 1000.0;
            bl += (predicted - back).max(0.0);
        }
        bl /= backlash.len() as f64;
        fits[i] = MotorFit {
            up_per_s: rate[0],
            down_per_s: rate[1],
            lag_up_ms: lag[0],
            lag_down_ms: lag[1],
            backlash: bl,
        };
        // Return the joint to where it started with the fitted model (the
        // last pulse ran +, so a move back - pays the backlash).
        let now = probe.joints()?.to_array()[i];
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
            driver.run_move(&cmd)?;
        }
    }
    let lags: Vec<f64> = fits
        .iter()
        .flat_map(|f| [f.lag_up_ms, f.lag_down_ms])
        .collect();
    Ok(MotorCalibration {
        start_lag_ms: lags.iter().sum::<f64>() / lags.len() as f64,
        fits,
    })
}
