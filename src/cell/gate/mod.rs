//! The motion gate: the one way a MOVE reaches the arm.
//!
//! Every motor command of every command (the pick cycle, the motor
//! calibration, the repeatability test, `jog`) is checked here against the
//! pose the caller believes the arm is in, and only then sent:
//! - the pose must be confirmed (`None` is refused: nothing moves on a pose
//!   nobody knows, except an operator's `jog`, see [`MotionGate::jog`]);
//! - no motor may run longer than the config's `motors.max_move_ms`;
//! - no joint may end outside the config's limits (or farther outside than
//!   it starts);
//! - the fingertips' path, as the caller's motor model runs the MOVE, stays
//!   above [`FLOOR_CM`] (no deeper into the table than a grasp may press)
//!   and out of every keep-out zone it did not start in.
//!
//! Any refusal, and any error of the drive, sends motors-off before the
//! error is returned. The driver's `run_move` takes a [`GateToken`] that
//! only this module can make, so a MOVE sent any other way does not
//! compile; `tests/motion_gate.rs` checks that no other file of the
//! library writes a MOVE to the link.
//!
//! The gate does not keep a pose of its own: the caller's filter (or dead
//! reckoning) hands it the belief with every command, so the gate's pose
//! never lags the estimate's corrections.

pub mod token;

pub use token::GateToken;

use nalgebra::Point3;

use super::ports::{ArmDriver, DriveError};
use crate::arm::motion::{
    JointState, JointTracker, MotionError, MotorCommand, MotorModel, PlanMode,
};
use crate::arm::path::{FLOOR_CM, move_samples};
use crate::arm::{ArmModel, Joints, MOTORS};
use crate::config::{CellConfig, MOTOR_NAMES};
use crate::domain::{JointLimits, Range};

/// How far past a limit a MOVE may end (rad for the rotary joints, cm for
/// the gripper): the rounding of a plan's whole milliseconds, not more.
const LIMIT_TOLERANCE: [f64; MOTORS] = [0.01, 0.01, 0.01, 0.01, 0.05];

/// Why the gate did not send a MOVE.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("the arm's pose is not confirmed: nothing moves until it is")]
    Unconfirmed,
    #[error("{motor} would run {ms} ms, longer than motors.max_move_ms ({max_ms} ms)")]
    TooLong {
        motor: &'static str,
        ms: u32,
        max_ms: u32,
    },
    #[error("{motor} would end at {end:.1} {unit}, outside its limits [{min:.1}, {max:.1}]")]
    OutOfLimits {
        motor: &'static str,
        end: f64,
        min: f64,
        max: f64,
        unit: &'static str,
    },
    #[error(
        "the fingertips would go to {lowest_cm:.2} cm above the table, below the {floor_cm:.2} cm no move may pass"
    )]
    Table { lowest_cm: f64, floor_cm: f64 },
    #[error("the fingertips would enter the keep-out zone `{zone}`")]
    KeepOut { zone: String },
    #[error("a jog runs one motor, not {motors}")]
    JogMotors { motors: usize },
}

/// What became of a MOVE given to the gate.
#[derive(Debug, thiserror::Error)]
pub enum GateError {
    /// The gate refused it: nothing was sent but motors-off.
    #[error("motion refused: {0}")]
    Refused(Refusal),
    /// It was sent and did not run to its end (motors-off sent after).
    #[error(transparent)]
    Drive(DriveError),
}

/// What a caller believes of the arm's pose while the gate drives it: dead
/// reckoning, or the pose estimate. The gate plans each leg from it and
/// hands it every MOVE the device ran.
pub trait Belief {
    /// The believed pose.
    fn state(&self) -> &JointState;
    /// The motor model plans and predictions use now.
    fn motors(&self) -> MotorModel;
    /// The device ran `ran` (ms per motor): advance the belief.
    fn ran(&mut self, ran: &MotorCommand);
}

/// Why a drive through legs stopped.
#[derive(Debug, thiserror::Error)]
pub enum LegError {
    /// A leg could not be planned (a limit, a move too long to split).
    #[error(transparent)]
    Motion(#[from] MotionError),
    /// The gate refused a MOVE, or one it sent failed.
    #[error(transparent)]
    Gate(#[from] GateError),
}

/// The checks every MOVE passes, built from the cell's config.
#[derive(Debug, Clone)]
pub struct MotionGate {
    /// the limits, the keep-outs and the table, from the config
    arm: ArmModel,
    max_move_ms: u32,
}

impl MotionGate {
    /// The gate of an arm whose motors may run at most `max_move_ms` in one
    /// MOVE (the config's `motors.max_move_ms`).
    pub fn new(arm: ArmModel, max_move_ms: u32) -> MotionGate {
        MotionGate { arm, max_move_ms }
    }

    pub fn from_config(cfg: &CellConfig) -> MotionGate {
        MotionGate::new(ArmModel::from_config(cfg), cfg.motors.max_move_ms)
    }

    /// Check `cmd` from the believed pose `belief` as `model` would run it;
    /// nothing is sent.
    pub fn check(
        &self,
        belief: Option<&JointState>,
        model: &MotorModel,
        cmd: &MotorCommand,
    ) -> Result<(), Refusal> {
        self.check_time(cmd)?;
        let Some(from) = belief.filter(|b| b.joints.to_array().iter().all(|v| v.is_finite()))
        else {
            return Err(Refusal::Unconfirmed);
        };
        self.check_limits(from, model, cmd)?;
        self.check_path(from, model, cmd)
    }

    /// Check `cmd` (see [`MotionGate::check`]) and send it; the ms each
    /// motor ran. Motors-off is sent after any refusal or drive error.
    pub fn run<D: ArmDriver + ?Sized>(
        &self,
        driver: &mut D,
        belief: Option<&JointState>,
        model: &MotorModel,
        cmd: &MotorCommand,
    ) -> Result<MotorCommand, GateError> {
        match self.check(belief, model, cmd) {
            Ok(()) => send(driver, cmd),
            Err(r) => Err(refuse(driver, cmd, r)),
        }
    }

    /// Drive to each of `legs` in turn: each planned from the belief with
    /// its motor model, every MOVE through [`MotionGate::run`], the belief
    /// advanced by what the device ran. The MOVEs run, in order.
    pub fn drive_legs<D: ArmDriver + ?Sized, B: Belief + ?Sized>(
        &self,
        driver: &mut D,
        belief: &mut B,
        legs: &[Joints],
        mode: PlanMode,
    ) -> Result<Vec<MotorCommand>, LegError> {
        let mut ran_all = Vec::new();
        for leg in legs {
            let motors = belief.motors();
            let plan = motors.plan(belief.state(), leg, mode)?;
            for cmd in &plan.moves {
                let ran = self.run(driver, Some(belief.state()), &motors, cmd)?;
                belief.ran(&ran);
                ran_all.push(ran);
            }
        }
        Ok(ran_all)
    }

    /// Whether every MOVE of `legs`, each leg planned from where the last
    /// left the arm by dead reckoning with `motors`, would pass
    /// [`MotionGate::check`] from `from`; nothing is sent. The first
    /// refusal or planning error.
    pub fn check_legs(
        &self,
        from: &JointState,
        motors: &MotorModel,
        legs: &[Joints],
        mode: PlanMode,
    ) -> Result<(), LegError> {
        let tracker = JointTracker::new(motors.clone());
        let mut cur = *from;
        for leg in legs {
            let plan = motors.plan(&cur, leg, mode)?;
            for cmd in &plan.moves {
                self.check(Some(&cur), motors, cmd)
                    .map_err(|r| LegError::Gate(GateError::Refused(r)))?;
                cur = tracker.apply(&cur, cmd);
            }
        }
        Ok(())
    }

    /// The one MOVE without a confirmed pose: an operator's jog of one
    /// motor, by hand, watching the arm (it is how an arm whose pose is lost
    /// is brought home). Only its time is checked; the pose stays
    /// unconfirmed for everything else.
    pub fn jog<D: ArmDriver + ?Sized>(
        &self,
        driver: &mut D,
        cmd: &MotorCommand,
    ) -> Result<MotorCommand, GateError> {
        let running = cmd.iter().filter(|&&v| v != 0).count();
        let checked = if running == 1 {
            self.check_time(cmd)
        } else {
            Err(Refusal::JogMotors { motors: running })
        };
        match checked {
            Ok(()) => send(driver, cmd),
            Err(r) => Err(refuse(driver, cmd, r)),
        }
    }

    fn check_time(&self, cmd: &MotorCommand) -> Result<(), Refusal> {
        for (i, v) in cmd.iter().enumerate() {
            if v.unsigned_abs() > self.max_move_ms {
                return Err(Refusal::TooLong {
                    motor: MOTOR_NAMES[i],
                    ms: v.unsigned_abs(),
                    max_ms: self.max_move_ms,
                });
            }
        }
        Ok(())
    }

    fn limit(&self, i: usize) -> Range {
        if i < 4 {
            self.arm.limits.rotary_rad[i]
        } else {
            self.arm.limits.gripper_cm
        }
    }

    /// Every motor that runs ends within its limits, or no farther outside
    /// than it started. Predicted without the model's clamping at the
    /// limits, which is how the arm stalls, not where it is allowed to go.
    fn check_limits(
        &self,
        from: &JointState,
        model: &MotorModel,
        cmd: &MotorCommand,
    ) -> Result<(), Refusal> {
        let mut free = model.clone();
        let open = Range {
            min: f64::NEG_INFINITY,
            max: f64::INFINITY,
        };
        free.limits = JointLimits {
            rotary_rad: [open; 4],
            gripper_cm: open,
        };
        let start = from.joints.to_array();
        let end = JointTracker::new(free).apply(from, cmd).joints.to_array();
        for i in 0..MOTORS {
            if cmd[i] == 0 {
                continue;
            }
            let lim = self.limit(i);
            let outside = |v: f64| (lim.min - v).max(v - lim.max);
            if outside(end[i]) > LIMIT_TOLERANCE[i] && outside(end[i]) > outside(start[i]) + 1e-9 {
                let k = if i < 4 {
                    180.0 / std::f64::consts::PI
                } else {
                    1.0
                };
                return Err(Refusal::OutOfLimits {
                    motor: MOTOR_NAMES[i],
                    end: end[i] * k,
                    min: lim.min * k,
                    max: lim.max * k,
                    unit: if i < 4 { "deg" } else { "cm" },
                });
            }
        }
        Ok(())
    }

    /// The fingertips' path stays above the floor (or no lower than it
    /// starts) and out of the keep-out zones it does not start in.
    fn check_path(
        &self,
        from: &JointState,
        model: &MotorModel,
        cmd: &MotorCommand,
    ) -> Result<(), Refusal> {
        let tracker = JointTracker::new(model.clone());
        let start = self.arm.tip_table(&from.joints);
        let start_zone = self.arm.keepout_at(Point3::from(start)).map(|k| &k.name);
        let floor = FLOOR_CM.min(start.z);
        let mut lowest = f64::INFINITY;
        for s in move_samples(&tracker, from, cmd) {
            let p = self.arm.tip_table(&s.joints);
            lowest = lowest.min(p.z);
            if let Some(k) = self.arm.keepout_at(Point3::from(p))
                && Some(&k.name) != start_zone
            {
                return Err(Refusal::KeepOut {
                    zone: k.name.clone(),
                });
            }
        }
        if lowest < floor - 1e-9 {
            return Err(Refusal::Table {
                lowest_cm: lowest,
                floor_cm: floor,
            });
        }
        Ok(())
    }
}

/// Send a checked MOVE; motors-off after a drive error.
fn send<D: ArmDriver + ?Sized>(
    driver: &mut D,
    cmd: &MotorCommand,
) -> Result<MotorCommand, GateError> {
    let result = driver.run_move(cmd, GateToken::new());
    if crate::record::active() {
        let outcome = match &result {
            Ok(ran) => serde_json::json!({ "sent": cmd, "ran": ran }),
            Err(e) => serde_json::json!({ "sent": cmd, "error": e.to_string() }),
        };
        crate::record::json(crate::record::Topic::MotorCommand, &outcome);
    }
    result.map_err(|e| {
        motors_off(driver);
        GateError::Drive(e)
    })
}

/// Motors-off after a refusal of `cmd`; the refusal as the error (and on
/// the flight recorder, if one runs).
fn refuse<D: ArmDriver + ?Sized>(driver: &mut D, cmd: &MotorCommand, r: Refusal) -> GateError {
    if crate::record::active() {
        crate::record::json(
            crate::record::Topic::MotorCommand,
            &serde_json::json!({ "refused": cmd, "why": r.to_string() }),
        );
    }
    motors_off(driver);
    GateError::Refused(r)
}

fn motors_off<D: ArmDriver + ?Sized>(driver: &mut D) {
    if let Err(e) = driver.motors_off() {
        tracing::warn!("motors-off after a stopped or refused move: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Records every MOVE that reaches it and every motors-off.
    #[derive(Default)]
    struct Recorder {
        moves: Vec<MotorCommand>,
        offs: usize,
        fail: bool,
    }

    impl ArmDriver for Recorder {
        fn run_move(
            &mut self,
            cmd: &MotorCommand,
            _: GateToken,
        ) -> Result<MotorCommand, DriveError> {
            self.moves.push(*cmd);
            if self.fail {
                Err(DriveError::Stopped)
            } else {
                Ok(*cmd)
            }
        }
        fn motors_off(&mut self) -> Result<(), DriveError> {
            self.offs += 1;
            Ok(())
        }
        fn estop(&mut self) -> Result<(), DriveError> {
            Ok(())
        }
    }

    fn setup() -> (CellConfig, MotionGate, MotorModel) {
        let cfg = CellConfig::default_cell().unwrap();
        let gate = MotionGate::from_config(&cfg);
        let motors = MotorModel::new(cfg.motors, cfg.limits);
        (cfg, gate, motors)
    }

    /// A pose over the middle of the workspace, 5 cm up, pointing down.
    fn over_table(cfg: &CellConfig) -> JointState {
        let arm = ArmModel::from_config(cfg);
        let s = arm
            .ik_table(Point3::new(15.0, 10.0, 5.0), -std::f64::consts::FRAC_PI_2)
            .unwrap();
        JointState::at(Joints {
            gripper_cm: 2.0,
            ..s.joints
        })
    }

    /// The gate refuses `cmd` from `belief` with a refusal `ok` accepts:
    /// nothing reaches the driver, and motors-off is sent once.
    fn refused(
        belief: Option<&JointState>,
        cmd: MotorCommand,
        ok: impl Fn(&Refusal) -> bool,
    ) -> Refusal {
        let (_, gate, motors) = setup();
        let mut d = Recorder::default();
        match gate.run(&mut d, belief, &motors, &cmd) {
            Err(GateError::Refused(r)) => {
                assert!(ok(&r), "unexpected refusal {r}");
                assert!(d.moves.is_empty(), "a refused MOVE reached the driver");
                assert_eq!(d.offs, 1, "motors-off once after a refusal");
                r
            }
            other => panic!("{cmd:?} was not refused: {other:?}"),
        }
    }

    #[test]
    fn a_checked_move_reaches_the_driver_as_given() {
        let (cfg, gate, motors) = setup();
        let mut d = Recorder::default();
        let from = over_table(&cfg);
        let cmd = [300, 0, 0, 0, 200];
        assert_eq!(gate.run(&mut d, Some(&from), &motors, &cmd).unwrap(), cmd);
        assert_eq!(d.moves, vec![cmd]);
        assert_eq!(d.offs, 0);
    }

    #[test]
    fn nothing_moves_on_an_unconfirmed_pose() {
        refused(None, [300, 0, 0, 0, 0], |r| *r == Refusal::Unconfirmed);
        let mut lost = JointState::at(Joints::from_array([f64::NAN; MOTORS]));
        lost.joints.gripper_cm = 1.0;
        refused(Some(&lost), [300, 0, 0, 0, 0], |r| {
            *r == Refusal::Unconfirmed
        });
    }

    #[test]
    fn an_over_long_move_is_refused_before_anything_else() {
        let (cfg, ..) = setup();
        let ms = cfg.motors.max_move_ms as i32 + 1;
        let r = refused(Some(&over_table(&cfg)), [0, 0, -ms, 0, 0], |r| {
            matches!(r, Refusal::TooLong { motor: "elbow", .. })
        });
        assert!(r.to_string().contains("max_move_ms"), "{r}");
        // also without a pose: the time is the first check
        refused(None, [ms, 0, 0, 0, 0], |r| {
            matches!(r, Refusal::TooLong { .. })
        });
    }

    #[test]
    fn a_move_past_a_limit_is_refused_and_one_back_inside_is_not() {
        let (cfg, gate, motors) = setup();
        // from home (wrist -30 deg, its limit 20) 3 s of wrist up is about 70 deg
        let home = JointState::at(cfg.home);
        let r = refused(Some(&home), [0, 0, 0, 3000, 0], |r| {
            matches!(r, Refusal::OutOfLimits { motor: "wrist", .. })
        });
        assert!(r.to_string().contains("deg"), "{r}");
        // a joint believed a little outside may come back in
        let mut a = cfg.home.to_array();
        a[3] = cfg.limits.rotary_rad[3].max + 0.05;
        let beyond = JointState::at(Joints::from_array(a));
        let mut d = Recorder::default();
        gate.run(&mut d, Some(&beyond), &motors, &[0, 0, 0, -600, 0])
            .unwrap();
        // but not go farther out
        assert!(matches!(
            gate.check(Some(&beyond), &motors, &[0, 0, 0, 600, 0]),
            Err(Refusal::OutOfLimits { motor: "wrist", .. })
        ));
        assert_eq!(d.moves.len(), 1);
    }

    #[test]
    fn a_path_into_the_table_is_refused() {
        let (cfg, gate, motors) = setup();
        let from = over_table(&cfg);
        // shoulder and elbow down together drive the fingers into the table
        let r = refused(Some(&from), [0, -3000, -3000, 0, 0], |r| {
            matches!(r, Refusal::Table { .. })
        });
        assert!(r.to_string().contains("below"), "{r}");
        // the same check as a plain question: a short move is fine
        assert_eq!(
            gate.check(Some(&from), &motors, &[0, -100, 0, 0, 0]),
            Ok(())
        );
    }

    #[test]
    fn a_path_into_a_keep_out_zone_is_refused() {
        let (cfg, ..) = setup();
        let zone = &cfg.workspace.keepout[0];
        let arm = ArmModel::from_config(&cfg);
        // beside the zone, the base turned so that the next degrees enter it
        let (x, y) = (zone.x_cm.min - 1.0, (zone.y_cm.min + zone.y_cm.max) / 2.0);
        let s = arm.ik_table(Point3::new(x, y, 5.0), -1.2).unwrap();
        let from = JointState::at(Joints {
            gripper_cm: 2.0,
            ..s.joints
        });
        // the base turns clockwise (toward +x) when it runs down
        let r = refused(Some(&from), [-1500, 0, 0, 0, 0], |r| {
            matches!(r, Refusal::KeepOut { .. })
        });
        assert!(r.to_string().contains(&zone.name), "{r}");
    }

    /// Dead reckoning for the test: the model's tracker.
    struct Reckoned(JointState, JointTracker);

    impl Belief for Reckoned {
        fn state(&self) -> &JointState {
            &self.0
        }
        fn motors(&self) -> MotorModel {
            self.1.model.clone()
        }
        fn ran(&mut self, ran: &MotorCommand) {
            self.0 = self.1.apply(&self.0, ran);
        }
    }

    #[test]
    fn legs_are_driven_through_the_gate_and_advance_the_belief() {
        let (cfg, gate, motors) = setup();
        let from = over_table(&cfg);
        let mut a = from.joints.to_array();
        a[0] += 0.2;
        let mid = Joints::from_array(a);
        a[4] += 1.0;
        let end = Joints::from_array(a);
        let mut b = Reckoned(from, JointTracker::new(motors.clone()));
        let mut d = Recorder::default();
        let ran = gate
            .drive_legs(&mut d, &mut b, &[mid, end], PlanMode::Concurrent)
            .unwrap();
        assert_eq!(
            ran, d.moves,
            "every MOVE reached the driver and was returned"
        );
        assert!(ran.len() >= 2);
        let got = b.0.joints.to_array();
        for i in 0..MOTORS {
            assert!(
                (got[i] - a[i]).abs() < 0.01,
                "motor {i}: {} vs {}",
                got[i],
                a[i]
            );
        }
        // a leg past a limit is a planning error: nothing is sent
        let mut far = a;
        far[3] = cfg.limits.rotary_rad[3].max + 0.5;
        let mut d = Recorder::default();
        let e = gate.drive_legs(
            &mut d,
            &mut b,
            &[Joints::from_array(far)],
            PlanMode::Concurrent,
        );
        assert!(matches!(e, Err(LegError::Motion(_))), "{e:?}");
        assert!(d.moves.is_empty());
    }

    #[test]
    fn a_failed_move_turns_the_motors_off() {
        let (cfg, gate, motors) = setup();
        let mut d = Recorder {
            fail: true,
            ..Recorder::default()
        };
        let from = over_table(&cfg);
        let e = gate.run(&mut d, Some(&from), &motors, &[300, 0, 0, 0, 0]);
        assert!(matches!(e, Err(GateError::Drive(DriveError::Stopped))));
        assert_eq!((d.moves.len(), d.offs), (1, 1));
    }

    #[test]
    fn a_jog_needs_no_pose_but_one_motor_and_a_bounded_time() {
        let (cfg, gate, _) = setup();
        let mut d = Recorder::default();
        gate.jog(&mut d, &[0, 0, 0, -400, 0]).unwrap();
        assert_eq!(d.moves, vec![[0, 0, 0, -400, 0]]);
        let too_long = cfg.motors.max_move_ms as i32 + 1;
        for cmd in [[too_long, 0, 0, 0, 0], [100, 100, 0, 0, 0], [0; MOTORS]] {
            let mut d = Recorder::default();
            assert!(matches!(gate.jog(&mut d, &cmd), Err(GateError::Refused(_))));
            assert!(d.moves.is_empty());
            assert_eq!(d.offs, 1);
        }
    }
}
