//! The arm's pose estimate: an extended Kalman filter over the five joints
//! and the motors' common rate factor (the battery sags and slows every
//! motor alike).
//!
//! The OWI arm has no encoders, so the prediction is dead reckoning: each
//! MOVE, as the device reports it ran, advances the mean through the motor
//! model ([`JointTracker`]) and adds the motors' scatter to the covariance
//! (a share of each joint's travel, the start lag's scatter, and a reversal's
//! backlash). An observation is a camera ray through a ball on the arm: the
//! ball's modelled centre should lie on it. Each observation corrects the
//! whole state by its own covariance (an iterated update, since the camera
//! is far from linear over a few degrees), and is refused when it is too far
//! from the prediction to be the same ball ([`GATE_NIS_PER_DOF`]).
//!
//! Pure: no I/O; the cell feeds it the moves and the rays.

use nalgebra::{DMatrix, DVector, SMatrix, SVector, Vector3};

use super::motion::{JointState, JointTracker, MotorCommand, MotorModel};
use super::{ArmModel, Joints, MOTORS};
use crate::domain::JointLimits;

/// The state: base, shoulder, elbow, wrist (rad), gripper (cm), rate factor.
pub const STATE: usize = MOTORS + 1;
/// Index of the rate factor in the state.
pub const RATE: usize = MOTORS;

pub type StateVector = SVector<f64, STATE>;
/// Residuals that should be zero at the true state, and their sd.
type Residuals<'a> = dyn Fn(&StateVector) -> (DVector<f64>, DVector<f64>) + 'a;
pub type StateCov = SMatrix<f64, STATE, STATE>;

/// A DC motor's travel scatters from move to move (the same on-time does
/// not give the same travel twice): by this fraction of the travel (sd)...
pub const MOVE_RATE_SD: f64 = 0.02;

/// ...and by this much start lag (ms, sd). Both are assumptions about the
/// arm, not measured: the OWI's gearmotors under one battery.
pub const MOVE_LAG_SD_MS: f64 = 10.0;

/// What the filter allows for the motor model's own error, per move, as a
/// share of the travel: the move-to-move scatter ([`MOVE_RATE_SD`]) and the
/// calibrated rates' error (`calibrate motors` finds them within 1 - 2 %,
/// docs/marker.md), summed in quadrature.
pub const TRAVEL_SD: f64 = 0.03;

/// A reversal takes up a backlash that differs from the model's by this
/// share of it (sd): the OWI's gear play varies by some 30 % (OWI.md: 2 - 5
/// deg), and `calibrate motors` measures it within 1.5 deg.
pub const BACKLASH_SD: f64 = 0.3;

/// A closing gripper may stall on a part anywhere along its travel: this
/// share of the travel (sd) is added on each close.
pub const CLOSE_SD: f64 = 0.5;

/// The rate factor's random walk per second of motor on-time (sd): the
/// battery loses some 10 % over 15 - 30 minutes of motor time.
pub const RATE_WALK_SD_PER_S: f64 = 0.003;

/// How exactly the table stops the fingertips (cm, sd): the fingers' rubber
/// and the table's give.
pub const TABLE_CONTACT_SD_CM: f64 = 0.05;

/// An observation whose normalized innovation squared exceeds this per
/// degree of freedom (chi-square at about 1e-4 for 2 - 4 dof) is refused.
pub const GATE_NIS_PER_DOF: f64 = 9.0;

/// The rate factor is kept within this range (1 = as calibrated).
pub const RATE_RANGE: (f64, f64) = (0.7, 1.2);

/// A ray through the camera's centre and a ball's seen centre (table frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin_cm: [f64; 3],
    /// unit direction
    pub dir: [f64; 3],
    /// angular scatter of the seen centre (rad, sd): pixel sd over focal
    /// length
    pub sd_rad: f64,
    /// the ball's distance from the origin along the ray, from its
    /// apparent size, and its sd (cm); `None` where the ball was not seen
    /// whole
    pub range_cm: Option<(f64, f64)>,
}

/// One observation: a ray, and where the model puts the ball it went
/// through for given joints.
pub struct BallRay<'a> {
    pub ray: Ray,
    pub ball: &'a dyn Fn(&Joints) -> [f64; 3],
}

/// How an update went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateResult {
    /// normalized innovation squared of the prediction (chi-square with
    /// `dof` degrees of freedom for an honest filter)
    pub nis: f64,
    pub dof: usize,
    /// RMS distance of the balls from their rays after the update (cm)
    pub residual_cm: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum EstimateError {
    #[error(
        "the marker sighting is {nis:.0} (chi-square, {dof} dof) from the prediction: refused as not the ball, or the estimate has diverged"
    )]
    Refused { nis: f64, dof: usize },
    #[error("the update is singular (no ray constrains the pose)")]
    Singular,
}

/// Standard deviations of the tip (cm) in the arm's frame at a point, and
/// of the gripper's pitch (rad).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TipSd {
    /// across the arm (tangential)
    pub across_cm: f64,
    /// along the arm (radial)
    pub along_cm: f64,
    pub height_cm: f64,
    pub pitch_rad: f64,
}

/// The estimate: the dead-reckoned mean (with each motor's last direction,
/// for the backlash), the rate factor and their covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    pub state: JointState,
    pub rate_factor: f64,
    pub cov: StateCov,
    /// the joint limits the mean is kept within
    pub limits: JointLimits,
    /// per motor, the share of a move's travel the motor model may get
    /// wrong (sd): [`TRAVEL_SD`] for calibrated motors; more for motors the
    /// calibration has not measured yet
    pub travel_sd: [f64; MOTORS],
}

/// How well the arm's pose is known when the operator confirms it at home:
/// joints (rad; gripper cm) and the rate factor (sd).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub joint_sd: [f64; MOTORS],
    pub rate_sd: f64,
}

impl Prior {
    /// An arm put at home by eye: within some 1.5 deg a joint, 2 mm of
    /// opening; the rates as calibrated within 3 %.
    pub fn at_home() -> Prior {
        let d = 1.5_f64.to_radians();
        Prior {
            joint_sd: [d, d, d, d, 0.2],
            rate_sd: 0.03,
        }
    }

    /// What the estimate is widened to when a sighting contradicts it: the
    /// pose is found again from the sighting (10 deg a joint, 1 cm of
    /// opening). The rate factor keeps its own sd: one sighting says
    /// nothing about the battery.
    pub fn relocate() -> Prior {
        let d = 10.0_f64.to_radians();
        Prior {
            joint_sd: [d, d, d, d, 1.0],
            rate_sd: 0.0,
        }
    }
}

fn vector(s: &JointState, k: f64) -> StateVector {
    let a = s.joints.to_array();
    StateVector::from_fn(|i, _| if i < MOTORS { a[i] } else { k })
}

fn joints_of(x: &StateVector) -> Joints {
    Joints::from_array(std::array::from_fn(|i| x[i]))
}

/// Two unit vectors perpendicular to the unit vector `d` and to each other.
pub fn basis(d: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if d.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let u = d.cross(&a).normalize();
    (u, d.cross(&u))
}

impl PoseEstimate {
    pub fn new(at: JointState, prior: &Prior, limits: JointLimits) -> PoseEstimate {
        let mut cov = StateCov::zeros();
        for (i, sd) in prior.joint_sd.iter().enumerate() {
            cov[(i, i)] = sd * sd;
        }
        cov[(RATE, RATE)] = prior.rate_sd * prior.rate_sd;
        PoseEstimate {
            state: at,
            rate_factor: 1.0,
            cov,
            limits,
            travel_sd: [TRAVEL_SD; MOTORS],
        }
    }

    /// The mean joints.
    pub fn joints(&self) -> Joints {
        self.state.joints
    }

    /// Standard deviation of each state (rad; gripper cm; rate factor).
    pub fn sd(&self) -> [f64; STATE] {
        std::array::from_fn(|i| self.cov[(i, i)].max(0.0).sqrt())
    }

    /// The motor model the estimate's rate factor gives `calibrated`.
    pub fn motors(&self, calibrated: &MotorModel) -> MotorModel {
        calibrated.scaled(self.rate_factor)
    }

    /// Predict through one MOVE that ran `ran` (signed ms per motor, as the
    /// device reported it).
    pub fn predict(&mut self, calibrated: &MotorModel, ran: &MotorCommand) {
        let k = self.rate_factor;
        let before = self.state;
        let after = JointTracker::new(calibrated.scaled(k)).apply(&before, ran);
        let eps = 1e-4;
        let after_k = JointTracker::new(calibrated.scaled(k + eps)).apply(&before, ran);
        let (b, a, ak) = (
            before.joints.to_array(),
            after.joints.to_array(),
            after_k.joints.to_array(),
        );
        let mut f = StateCov::identity();
        let mut q = StateCov::zeros();
        let mut on_ms = 0.0_f64;
        for i in 0..MOTORS {
            if ran[i] == 0 {
                continue;
            }
            on_ms = on_ms.max(f64::from(ran[i].unsigned_abs()));
            f[(i, RATE)] = (ak[i] - a[i]) / eps;
            let dir: i8 = if ran[i] > 0 { 1 } else { -1 };
            let travel = (a[i] - b[i]).abs();
            let rate = calibrated.rate(i, dir) * k;
            let r = &calibrated.cfg.rates[i];
            let mut var =
                (self.travel_sd[i] * travel).powi(2) + (rate * MOVE_LAG_SD_MS / 1000.0).powi(2);
            if before.last_dir[i] != 0 && before.last_dir[i] != dir {
                var += (BACKLASH_SD * r.backlash).powi(2);
            }
            if i == 4 && dir < 0 {
                var += (CLOSE_SD * travel).powi(2);
            }
            q[(i, i)] = var;
        }
        q[(RATE, RATE)] = RATE_WALK_SD_PER_S.powi(2) * on_ms / 1000.0;
        self.cov = f * self.cov * f.transpose() + q;
        self.state = after;
    }

    /// Correct the estimate by rays through balls on the arm (one or more
    /// seen in the same picture). Refused, and the estimate unchanged, when
    /// the prediction is too far from them ([`GATE_NIS_PER_DOF`]).
    pub fn update(&mut self, obs: &[BallRay]) -> Result<UpdateResult, EstimateError> {
        self.update_gated(obs, true)
    }

    /// [`Self::update`] without the gate: the pose is found again from what
    /// is seen (after [`Self::widen`]); the caller judges the result by its
    /// residual.
    pub fn relocate(&mut self, obs: &[BallRay]) -> Result<UpdateResult, EstimateError> {
        self.update_gated(obs, false)
    }

    /// Correct the estimate by a direct reading of joint `i` (rad; gripper
    /// cm) with sd `sd`, as a probe that measures the joint itself gives
    /// it. Refused, and the estimate unchanged, when the reading is too far
    /// from the prediction ([`GATE_NIS_PER_DOF`]). The result's residual is
    /// in the joint's own unit.
    pub fn observe_joint(
        &mut self,
        i: usize,
        value: f64,
        sd: f64,
    ) -> Result<UpdateResult, EstimateError> {
        if i >= MOTORS || !value.is_finite() || !sd.is_finite() || sd <= 0.0 {
            return Err(EstimateError::Singular);
        }
        let resid = |x: &StateVector| {
            (
                DVector::from_element(1, x[i] - value),
                DVector::from_element(1, sd),
            )
        };
        self.solve(1, &resid, true)
    }

    fn update_gated(&mut self, obs: &[BallRay], gate: bool) -> Result<UpdateResult, EstimateError> {
        if obs.is_empty() {
            return Err(EstimateError::Singular);
        }
        let m: usize = obs
            .iter()
            .map(|o| 2 + usize::from(o.ray.range_cm.is_some()))
            .sum();
        // residuals: the ball's offset from its ray, across the ray (cm),
        // and their sd (the angular scatter at the ball's depth); along the
        // ray, its offset from the range its size gives
        let resid = |x: &StateVector| -> (DVector<f64>, DVector<f64>) {
            let j = joints_of(x);
            let mut r = DVector::zeros(m);
            let mut sd = DVector::zeros(m);
            let mut k = 0;
            for o in obs {
                let d = Vector3::from(o.ray.dir).normalize();
                let (u, v) = basis(d);
                let p = Vector3::from((o.ball)(&j)) - Vector3::from(o.ray.origin_cm);
                let s = o.ray.sd_rad * d.dot(&p).abs().max(1.0);
                r[k] = u.dot(&p);
                r[k + 1] = v.dot(&p);
                sd[k] = s;
                sd[k + 1] = s;
                k += 2;
                if let Some((range, range_sd)) = o.ray.range_cm {
                    r[k] = d.dot(&p) - range;
                    sd[k] = range_sd.max(1e-3);
                    k += 1;
                }
            }
            (r, sd)
        };
        self.solve(m, &resid, gate)
    }

    /// [`Self::predict`] through a MOVE in a cell with a table. The
    /// fingertips cannot be inside the table: it stops them (the twin's
    /// joint stalls there, the real arm's clutch slips). Where the move's
    /// prediction takes the tip below the surface, the mean is dead
    /// reckoned again joint by joint ([`apply_with_stalls`]): a joint whose
    /// step would push the tip into the table stalls where it reaches it,
    /// the others run on. Then the estimate is corrected by the contact
    /// ([`contact_height`]): a prediction well below the surface says the
    /// tip is on it (height 0, sd [`TABLE_CONTACT_SD_CM`]), which with a
    /// ball's ray fixes the pitch; one that only just reaches it says the
    /// tip is on the table or a little above it, and no more.
    /// Whether the table may have stopped the tip.
    pub fn predict_on_table(
        &mut self,
        calibrated: &MotorModel,
        ran: &MotorCommand,
        arm: &ArmModel,
    ) -> bool {
        let before = self.state;
        self.predict(calibrated, ran);
        let after = self.state.joints;
        let free_z = arm.tip_table(&after).z;
        if free_z >= 0.0 {
            return false;
        }
        let sd = self.tip_sd(arm, [0.0, 0.0]).height_cm;
        // the joints that would push the tip into the table stall as it
        // reaches it, the others run on
        let motors = calibrated.scaled(self.rate_factor);
        let stalled = apply_with_stalls(arm, &motors, &before, ran).joints;
        self.state.joints = stalled;
        let (mean, var) = contact_height(free_z, sd);
        self.contact_update(arm, mean, var);
        true
    }

    /// The update by the table's contact: the tip's height has the
    /// `mean` and variance `var` of [`contact_height`], stated as the
    /// pseudo-observation that turns the predicted height into them (a
    /// constrained Kalman filter's usual device); never tighter than
    /// [`TABLE_CONTACT_SD_CM`]. The cross-covariances of the rate factor
    /// are dropped by it: an approximation on the safe side (the joints'
    /// own variances stay).
    fn contact_update(&mut self, arm: &ArmModel, mean: f64, var: f64) -> bool {
        let z0 = arm.tip_table(&self.state.joints).z;
        let prior = self.tip_sd(arm, [0.0, 0.0]).height_cm.powi(2).max(1e-12);
        // the gain that leaves `var`, and the observation that moves the
        // height to `mean` with it
        let gain = (1.0 - var / prior).clamp(1e-3, 1.0);
        let r_var = (prior * (1.0 - gain) / gain).max(TABLE_CONTACT_SD_CM.powi(2));
        let gain = prior / (prior + r_var);
        let seen = z0 + (mean - z0) / gain;
        let r_sd = r_var.sqrt();
        let resid = |x: &StateVector| {
            let z = arm.tip_table(&joints_of(x)).z;
            (
                DVector::from_element(1, z - seen),
                DVector::from_element(1, r_sd),
            )
        };
        // a stall on the table says nothing about the motors' rates: the
        // rate factor is kept out of this update
        let (k, var_k) = (self.rate_factor, self.cov[(RATE, RATE)]);
        let cross: Vec<f64> = (0..STATE).map(|i| self.cov[(i, RATE)]).collect();
        for i in 0..MOTORS {
            self.cov[(i, RATE)] = 0.0;
            self.cov[(RATE, i)] = 0.0;
        }
        self.cov[(RATE, RATE)] = 0.0;
        let ok = self.solve(1, &resid, false).is_ok();
        self.rate_factor = k;
        self.cov[(RATE, RATE)] = var_k;
        if !ok {
            for (i, c) in cross.iter().enumerate().take(MOTORS) {
                self.cov[(i, RATE)] = *c;
                self.cov[(RATE, i)] = *c;
            }
        }
        ok
    }

    /// The iterated update for `m` residuals that should be zero.
    fn solve(
        &mut self,
        m: usize,
        resid: &Residuals<'_>,
        gate: bool,
    ) -> Result<UpdateResult, EstimateError> {
        let x0 = vector(&self.state, self.rate_factor);
        let jacobian = |x: &StateVector| -> DMatrix<f64> {
            let mut h = DMatrix::zeros(m, STATE);
            for i in 0..MOTORS {
                let step = 1e-5;
                let (mut xp, mut xm) = (*x, *x);
                xp[i] += step;
                xm[i] -= step;
                let d = (resid(&xp).0 - resid(&xm).0) / (2.0 * step);
                h.set_column(i, &d);
            }
            h
        };
        let p = DMatrix::from_fn(STATE, STATE, |i, j| self.cov[(i, j)]);
        let mut xi = x0;
        let mut gain: Option<(DMatrix<f64>, DMatrix<f64>, DMatrix<f64>)> = None;
        let mut nis = 0.0;
        // the MAP cost that the iterations must lower: the prior's term and
        // the rays' (a Gauss-Newton step from far away can overshoot, so a
        // step that raises it is halved)
        let p_inv = p
            .clone()
            .pseudo_inverse(1e-12)
            .map_err(|_| EstimateError::Singular)?;
        let cost = |x: &StateVector| {
            let (r, sd) = resid(x);
            let d = DVector::from_iterator(STATE, (x - x0).iter().copied());
            (d.transpose() * &p_inv * &d)[(0, 0)]
                + r.iter()
                    .zip(sd.iter())
                    .map(|(r, s)| (r / s).powi(2))
                    .sum::<f64>()
        };
        for it in 0..30 {
            let (r, sd) = resid(&xi);
            let h = jacobian(&xi);
            let rm = DMatrix::from_diagonal(&sd.map(|s| s * s));
            let s = &h * &p * h.transpose() + &rm;
            let s_inv = s.clone().try_inverse().ok_or(EstimateError::Singular)?;
            let dx = DVector::from_iterator(STATE, (x0 - xi).iter().copied());
            // innovation about the linearization point: z = 0 is seen
            let nu = -&r - &h * &dx;
            if it == 0 {
                nis = (nu.transpose() * &s_inv * &nu)[(0, 0)];
                if gate && nis > GATE_NIS_PER_DOF * m as f64 {
                    return Err(EstimateError::Refused { nis, dof: m });
                }
            }
            let k = &p * h.transpose() * &s_inv;
            let corr = &k * &nu;
            let full = x0 + StateVector::from_fn(|i, _| corr[i]) - xi;
            let now = cost(&xi);
            let mut alpha = 1.0;
            while alpha > 1.0 / 64.0 && cost(&(xi + full * alpha)) > now {
                alpha *= 0.5;
            }
            let step = full * alpha;
            xi += step;
            gain = Some((k, h, rm));
            if step.norm() < 1e-9 {
                break;
            }
        }
        let Some((k, h, rm)) = gain else {
            return Err(EstimateError::Singular);
        };
        // Joseph form: stays symmetric and positive
        let ikh = DMatrix::<f64>::identity(STATE, STATE) - &k * &h;
        let pn = &ikh * &p * ikh.transpose() + &k * &rm * k.transpose();
        let pn = (&pn + pn.transpose()) * 0.5;
        self.cov = StateCov::from_fn(|i, j| pn[(i, j)]);
        let mut a = self.state.joints.to_array();
        a.copy_from_slice(&xi.as_slice()[..MOTORS]);
        // a joint stalls at its stop: the mean stays within the limits
        // that dead reckoning keeps it in
        for (i, v) in a.iter_mut().enumerate() {
            let lim = if i < 4 {
                self.limits.rotary_rad[i]
            } else {
                self.limits.gripper_cm
            };
            *v = v.clamp(lim.min, lim.max);
        }
        self.state.joints = Joints::from_array(a);
        self.rate_factor = xi[RATE].clamp(RATE_RANGE.0, RATE_RANGE.1);
        let (r, _) = resid(&xi);
        Ok(UpdateResult {
            nis,
            dof: m,
            residual_cm: (r.norm_squared() / m as f64).sqrt(),
        })
    }

    /// Widen the covariance: the pose is to be found again from what is
    /// seen next (a sighting refused against a confident estimate may mean
    /// the estimate, not the sighting, is wrong).
    pub fn widen(&mut self, prior: &Prior) {
        let fresh = PoseEstimate::new(self.state, prior, self.limits);
        for i in 0..STATE {
            self.cov[(i, i)] = self.cov[(i, i)].max(fresh.cov[(i, i)]);
        }
    }

    /// The tip's and the pitch's standard deviations, in the arm's frame
    /// at the table point `at` (across, along the radial from the base to
    /// it, height).
    pub fn tip_sd(&self, arm: &ArmModel, at: [f64; 2]) -> TipSd {
        let x0 = vector(&self.state, self.rate_factor);
        let mut jac = SMatrix::<f64, 4, STATE>::zeros();
        let pose = |x: &StateVector| {
            let j = joints_of(x);
            let t = arm.tip_table(&j);
            nalgebra::Vector4::new(t.x, t.y, t.z, j.pitch_rad())
        };
        for i in 0..MOTORS {
            let step = 1e-5;
            let (mut xp, mut xm) = (x0, x0);
            xp[i] += step;
            xm[i] -= step;
            jac.set_column(i, &((pose(&xp) - pose(&xm)) / (2.0 * step)));
        }
        let c = jac * self.cov * jac.transpose();
        let base = arm.base_to_table(nalgebra::Point3::origin());
        let (dx, dy) = (at[0] - base.x, at[1] - base.y);
        let n = dx.hypot(dy).max(1e-9);
        let along = Vector3::new(dx / n, dy / n, 0.0);
        let across = Vector3::new(-dy / n, dx / n, 0.0);
        let c3 = c.fixed_view::<3, 3>(0, 0);
        let sd = |v: Vector3<f64>| (v.transpose() * c3 * v)[(0, 0)].max(0.0).sqrt();
        TipSd {
            across_cm: sd(across),
            along_cm: sd(along),
            height_cm: c[(2, 2)].max(0.0).sqrt(),
            pitch_rad: c[(3, 3)].max(0.0).sqrt(),
        }
    }
}

/// The tip's height after a move whose free prediction ends `free_z` cm
/// below the table's surface (`free_z` < 0) with sd `sd`: the true free end
/// is normal about it, and the table stops the tip at 0, so the height is
/// that normal rectified at 0. Its mean and variance. A prediction several
/// sd deep gives the surface itself (mean and variance about 0); one that
/// just reaches it gives a tip that may well be a little above it.
pub fn contact_height(free_z: f64, sd: f64) -> (f64, f64) {
    if sd <= 0.0 {
        return (free_z.max(0.0), 0.0);
    }
    let t = free_z / sd;
    let (cdf, pdf) = (
        normal_cdf(t),
        (-0.5 * t * t).exp() / (2.0 * std::f64::consts::PI).sqrt(),
    );
    let mean = free_z * cdf + sd * pdf;
    let second = (free_z * free_z + sd * sd) * cdf + free_z * sd * pdf;
    (mean.max(0.0), (second - mean * mean).max(0.0))
}

/// The standard normal distribution function (Abramowitz and Stegun
/// 7.1.26, error below 1.5e-7).
fn normal_cdf(t: f64) -> f64 {
    let x = t.abs() / std::f64::consts::SQRT_2;
    let k = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = k
        * (0.254_829_592
            + k * (-0.284_496_736
                + k * (1.421_413_741 + k * (-1.453_152_027 + k * 1.061_405_429))));
    let erf = 1.0 - poly * (-x * x).exp();
    if t >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}

/// Time slices a MOVE is cut into by [`apply_with_stalls`].
const STALL_SLICES: usize = 60;

/// Dead reckoning through one MOVE on a table, joint by joint. Each motor
/// runs as the model has it (start lag and gear play first, then its rate,
/// all motors ending when their on-time does), but a pitch joint (shoulder,
/// elbow, wrist) whose step would push the fingertips into the table goes
/// only as far as the surface and stalls there, its clutch slipping, while
/// the others run on. So a descent that reaches the table early keeps
/// moving the tip along it with the joints that do not lower it, as a real
/// arm does.
pub fn apply_with_stalls(
    model: &ArmModel,
    motors: &MotorModel,
    state: &JointState,
    cmd: &MotorCommand,
) -> JointState {
    let free = JointTracker::new(motors.clone()).apply(state, cmd);
    let (a, b) = (state.joints.to_array(), free.joints.to_array());
    let ends: [f64; MOTORS] = cmd.map(|m| f64::from(m.unsigned_abs()));
    let t_end = ends.iter().copied().fold(0.0, f64::max);
    if t_end <= 0.0 {
        return free;
    }
    // each joint travels at its rate over the last part of its on-time
    let span: [(f64, f64); MOTORS] = std::array::from_fn(|i| {
        let d = b[i] - a[i];
        let dir: i8 = if d > 0.0 { 1 } else { -1 };
        let rate = motors.rate(i, dir);
        let active = if rate > 0.0 {
            d.abs() / rate * 1000.0
        } else {
            0.0
        };
        ((ends[i] - active).max(0.0), ends[i])
    });
    let z = |q: &[f64; MOTORS]| model.tip_table(&Joints::from_array(*q)).z;
    let mut q = a;
    for k in 0..STALL_SLICES {
        let t0 = t_end * k as f64 / STALL_SLICES as f64;
        let t1 = t_end * (k + 1) as f64 / STALL_SLICES as f64;
        for i in 0..MOTORS {
            let (s0, s1) = span[i];
            let overlap = (t1.min(s1) - t0.max(s0)).max(0.0);
            if overlap <= 0.0 || s1 <= s0 {
                continue;
            }
            let step = (b[i] - a[i]) * overlap / (s1 - s0);
            let mut trial = q;
            trial[i] += step;
            if (1..4).contains(&i) && z(&trial) < 0.0 {
                if z(&q) < 0.0 {
                    continue;
                }
                // as far as the surface
                let (mut lo, mut hi) = (0.0, 1.0);
                for _ in 0..20 {
                    let mid = 0.5 * (lo + hi);
                    trial[i] = q[i] + step * mid;
                    if z(&trial) >= 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                trial[i] = q[i] + step * lo;
            }
            q = trial;
        }
    }
    JointState {
        joints: Joints::from_array(q),
        last_dir: free.last_dir,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::CellConfig;

    fn shipped() -> (CellConfig, ArmModel, MotorModel) {
        let cfg = CellConfig::default_cell().expect("shipped config");
        let arm = ArmModel::from_config(&cfg);
        let motors = MotorModel::new(cfg.motors, cfg.limits);
        (cfg, arm, motors)
    }

    /// A camera 35 cm above `over`, looking at `p`: the ray through it.
    fn ray_to(p: [f64; 3], over: [f64; 2]) -> Ray {
        let o = [over[0], over[1], 35.0];
        let d = Vector3::new(p[0] - o[0], p[1] - o[1], p[2] - o[2]).normalize();
        Ray {
            origin_cm: o,
            dir: [d.x, d.y, d.z],
            sd_rad: 1.0 / 560.0,
            range_cm: None,
        }
    }

    fn pose_deg(b: f64, s: f64, e: f64, w: f64) -> Joints {
        Joints {
            base_rad: b.to_radians(),
            shoulder_rad: s.to_radians(),
            elbow_rad: e.to_radians(),
            wrist_rad: w.to_radians(),
            gripper_cm: 3.0,
        }
    }

    #[test]
    fn prediction_grows_the_covariance_of_the_joints_that_ran() {
        let (cfg, _, motors) = shipped();
        let mut e = PoseEstimate::new(JointState::at(cfg.home), &Prior::at_home(), cfg.limits);
        let before = e.sd();
        e.predict(&motors, &[0, 2000, 0, 0, 0]);
        let after = e.sd();
        assert!(after[1] > before[1] * 1.05, "{before:?} -> {after:?}");
        assert_eq!(after[0], before[0]);
        assert_eq!(after[2], before[2]);
        // the shoulder's travel now depends on the rate factor
        assert!(e.cov[(1, RATE)].abs() > 0.0);
        // and the mean moved as the model says
        let dr = JointTracker::new(motors).apply(&JointState::at(cfg.home), &[0, 2000, 0, 0, 0]);
        assert_eq!(e.state, dr);
    }

    #[test]
    fn two_balls_seen_pull_the_estimate_to_the_true_pose() {
        let (cfg, arm, _) = shipped();
        let mk = cfg.marker;
        let fm = mk.finger.expect("the shipped cell has a finger marker");
        let truth = pose_deg(20.0, 40.0, -60.0, -70.0);
        // dead reckoning 3 deg off in the shoulder, 3 in the wrist, -2 in
        // the elbow: height and pitch wrong, the ball's image barely moved
        let mut guess = truth;
        guess.shoulder_rad += 3f64.to_radians();
        guess.elbow_rad -= 2f64.to_radians();
        guess.wrist_rad += 3f64.to_radians();
        let d4 = 4f64.to_radians();
        let prior = Prior {
            joint_sd: [d4, d4, d4, d4, 0.3],
            rate_sd: 0.05,
        };
        let mut e = PoseEstimate::new(JointState::at(guess), &prior, cfg.limits);
        // the camera 10 cm to the side of the arm's vertical plane: each
        // ray crosses the plane at a clear angle and fixes its ball in it
        let tip = arm.tip_table(&truth);
        let base = arm.base_to_table(nalgebra::Point3::origin());
        let radial = Vector3::new(tip.x - base.x, tip.y - base.y, 0.0).normalize();
        let over = [tip.x - 10.0 * radial.y, tip.y + 10.0 * radial.x];
        let gball = |j: &Joints| arm.marker_table(j, mk.offset_cm);
        let fball = |j: &Joints| arm.finger_marker_table(j, fm.radius_cm);
        let tip_err = |j: &Joints| (arm.tip_table(j) - arm.tip_table(&truth)).norm();
        let before = tip_err(&e.joints());
        let sd_before = e.tip_sd(&arm, [20.0, 10.0]);
        let obs = [
            BallRay {
                ray: ray_to(gball(&truth), over),
                ball: &gball,
            },
            BallRay {
                ray: ray_to(fball(&truth), over),
                ball: &fball,
            },
        ];
        let r = e.update(&obs).expect("accepted");
        let after = tip_err(&e.joints());
        let sd_after = e.tip_sd(&arm, [20.0, 10.0]);
        assert!(before > 0.5, "the guess is off: {before}");
        assert!(after < 0.25 * before, "{before} -> {after} ({r:?})");
        assert!(sd_after.height_cm < sd_before.height_cm);
        let pitch_err = (e.joints().pitch_rad() - truth.pitch_rad())
            .abs()
            .to_degrees();
        assert!(pitch_err < 1.5, "pitch {pitch_err} deg");
    }

    #[test]
    fn a_sighting_far_from_the_prediction_is_refused_and_changes_nothing() {
        let (cfg, arm, _) = shipped();
        let mk = cfg.marker;
        let truth = pose_deg(0.0, 40.0, -60.0, -70.0);
        let mut e = PoseEstimate::new(JointState::at(truth), &Prior::at_home(), cfg.limits);
        let gball = |j: &Joints| arm.marker_table(j, mk.offset_cm);
        let truth_ball = gball(&truth);
        let mut far = truth_ball;
        far[1] += 8.0;
        let before = e;
        let obs = [BallRay {
            ray: ray_to(far, [10.0, 0.0]),
            ball: &gball,
        }];
        assert!(matches!(e.update(&obs), Err(EstimateError::Refused { .. })));
        assert_eq!(e, before);
        // widened, the same sighting is taken and the ball put on its ray
        e.widen(&Prior::relocate());
        let r = e.relocate(&obs).expect("relocated");
        assert!(r.residual_cm < 0.05, "{r:?}");
        let p = gball(&e.joints());
        let moved = (Vector3::from(p) - Vector3::from(truth_ball)).norm();
        assert!(
            moved > 3.0,
            "the ball moved {moved} cm to the sighting's ray: {p:?}"
        );
    }

    #[test]
    fn a_move_into_the_table_stalls_where_the_tip_meets_it() {
        let (cfg, arm, motors) = shipped();
        let ik = arm
            .ik_table(
                nalgebra::Point3::new(16.0, 8.0, 1.0),
                -std::f64::consts::FRAC_PI_2,
            )
            .expect("reachable");
        let start = PoseEstimate::new(JointState::at(ik.joints), &Prior::at_home(), cfg.limits);
        // the elbow down for 2 s: dead reckoning alone puts the tip well
        // below the table
        let down = [0, 0, -2000, 0, 0];
        let mut plain = start;
        plain.predict(&motors, &down);
        assert!(arm.tip_table(&plain.joints()).z < -1.0);
        let mut e = start;
        assert!(e.predict_on_table(&motors, &down, &arm));
        let tip = arm.tip_table(&e.joints());
        assert!(tip.z.abs() < 0.05, "tip at {} cm", tip.z);
        // it stopped on the way down, short of the dead-reckoned joints
        let (a, b, c) = (
            start.joints().elbow_rad,
            e.joints().elbow_rad,
            plain.joints().elbow_rad,
        );
        assert!(a > b && b > c, "{a} > {b} > {c}");
        let sd = e.tip_sd(&arm, [16.0, 8.0]);
        assert!(sd.height_cm < 0.1, "{sd:?}");
        assert!(sd.height_cm < plain.tip_sd(&arm, [16.0, 8.0]).height_cm);
        // the stall says nothing about the battery
        assert_eq!(e.rate_factor, start.rate_factor);
        // a move that stays above the table is a plain prediction
        let mut up = start;
        let mut up_plain = start;
        assert!(!up.predict_on_table(&motors, &[0, 0, 500, 0, 0], &arm));
        up_plain.predict(&motors, &[0, 0, 500, 0, 0]);
        assert_eq!(up, up_plain);
    }

    #[test]
    fn on_the_table_the_joints_that_would_dig_in_stall_and_the_others_run_on() {
        let (_, arm, motors) = shipped();
        let ik = arm
            .ik_table(
                nalgebra::Point3::new(16.0, 8.0, 0.5),
                -std::f64::consts::FRAC_PI_2,
            )
            .expect("reachable");
        let start = JointState::at(ik.joints);
        // the elbow down for 2 s (it reaches the table early) and the base
        // turning for 1 s (it never lowers the tip)
        let cmd = [800, 0, -2000, 0, 0];
        let free = JointTracker::new(motors.clone()).apply(&start, &cmd);
        assert!(arm.tip_table(&free.joints).z < -1.0);
        let s = apply_with_stalls(&arm, &motors, &start, &cmd);
        let tip = arm.tip_table(&s.joints).z;
        assert!(tip.abs() < 0.01, "tip {tip} cm above the table");
        // the base ran its whole travel, the elbow stopped on the way down
        assert!((s.joints.base_rad - free.joints.base_rad).abs() < 1e-9);
        let (a, b, c) = (
            start.joints.elbow_rad,
            s.joints.elbow_rad,
            free.joints.elbow_rad,
        );
        assert!(a > b && b > c, "{a} > {b} > {c}");
        // a move that stays above the table is plain dead reckoning
        let up = [0, 0, 500, 0, 0];
        let (a, b) = (
            apply_with_stalls(&arm, &motors, &start, &up)
                .joints
                .to_array(),
            JointTracker::new(motors.clone())
                .apply(&start, &up)
                .joints
                .to_array(),
        );
        assert!(
            (0..MOTORS).all(|i| (a[i] - b[i]).abs() < 1e-9),
            "{a:?} {b:?}"
        );
    }

    #[test]
    fn a_contact_that_only_just_reaches_the_table_leaves_the_tip_maybe_above_it() {
        let sd = 0.2;
        // just at the surface: half the time above it (the rectified normal)
        let (m, v) = contact_height(-1e-9, sd);
        assert!(
            (m - sd / (2.0 * std::f64::consts::PI).sqrt()).abs() < 1e-6,
            "{m}"
        );
        assert!(
            (v - sd * sd * (0.5 - 1.0 / (2.0 * std::f64::consts::PI))).abs() < 1e-6,
            "{v}"
        );
        // several sd deep: on the surface, and known to be
        let (m, v) = contact_height(-4.0 * sd, sd);
        assert!(m < 1e-3 && v < 1e-5, "{m} {v}");
        // in between, deeper is lower and surer
        let (m1, v1) = contact_height(-0.5 * sd, sd);
        let (m2, v2) = contact_height(-1.5 * sd, sd);
        assert!(m1 > m2 && v1 > v2, "{m1} {m2} {v1} {v2}");
        assert!((normal_cdf(1.0) - 0.841_344_7).abs() < 1e-6);
        assert!((normal_cdf(-2.0) - 0.022_750_1).abs() < 1e-6);
    }

    #[test]
    fn an_empty_observation_is_an_error_not_a_panic() {
        let (cfg, _, _) = shipped();
        let mut e = PoseEstimate::new(JointState::at(cfg.home), &Prior::at_home(), cfg.limits);
        assert_eq!(e.update(&[]), Err(EstimateError::Singular));
        assert_eq!(
            e.observe_joint(1, f64::NAN, 1e-3),
            Err(EstimateError::Singular)
        );
        assert_eq!(e.observe_joint(9, 0.0, 1e-3), Err(EstimateError::Singular));
        assert_eq!(e.observe_joint(1, 0.0, 0.0), Err(EstimateError::Singular));
    }

    #[test]
    fn a_joint_reading_fixes_that_joint_and_what_its_travel_taught() {
        let (cfg, _, motors) = shipped();
        let mut e = PoseEstimate::new(JointState::at(cfg.home), &Prior::at_home(), cfg.limits);
        e.predict(&motors, &[0, 3000, 0, 0, 0]);
        let predicted = e.joints().shoulder_rad;
        let sd = e.sd()[1];
        // the shoulder truly ran 5 % faster than the model: 1.5 sd or so
        let seen = cfg.home.shoulder_rad + (predicted - cfg.home.shoulder_rad) * 1.05;
        let r = e.observe_joint(1, seen, 1e-4).expect("a plausible reading");
        assert_eq!(r.dof, 1);
        assert!((e.joints().shoulder_rad - seen).abs() < 2e-4);
        assert!(e.sd()[1] < 2e-4 && e.sd()[1] < sd / 10.0, "{:?}", e.sd());
        // the travel says the motors run fast: the rate factor rose
        assert!(e.rate_factor > 1.0, "{}", e.rate_factor);
        // a joint not read keeps its mean
        assert_eq!(e.joints().base_rad, cfg.home.base_rad);
        // a reading far beyond the prediction's scatter is refused
        let before = e;
        assert!(matches!(
            e.observe_joint(1, seen + 0.5, 1e-4),
            Err(EstimateError::Refused { .. })
        ));
        assert_eq!(e, before);
    }

    #[test]
    fn a_motor_whose_rates_are_not_yet_measured_scatters_more() {
        let (cfg, _, motors) = shipped();
        let prior = Prior::at_home();
        let mut known = PoseEstimate::new(JointState::at(cfg.home), &prior, cfg.limits);
        let mut unknown = known;
        unknown.travel_sd[1] = 0.3;
        let run = [0, 3000, 0, 0, 0];
        known.predict(&motors, &run);
        unknown.predict(&motors, &run);
        assert_eq!(known.joints(), unknown.joints());
        assert!(
            unknown.sd()[1] > 3.0 * known.sd()[1],
            "{:?} {:?}",
            unknown.sd(),
            known.sd()
        );
        assert_eq!(unknown.sd()[0], known.sd()[0]);
    }
}
