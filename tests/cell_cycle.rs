//! The cycle executor against scripted eyes and a recording driver: the
//! paths an operator sees, and that nothing moves after an error.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;

use pickcell::arm::ArmModel;
use pickcell::arm::estimate::Ray;
use pickcell::arm::motion::MotorCommand;
use pickcell::cell::cycle::{
    ArmDriver, Cycle, DriveError, Eyes, EyesError, Look, MarkerLook, Sighting,
};
use pickcell::cell::gate::GateToken;
use pickcell::cell::state::{CellState, Outcome, SkipReason};
use pickcell::config::CellConfig;
use pickcell::link::client::LinkError;
use pickcell::link::clock::{Clock, VirtualClock};
use pickcell::vision::VisionError;

struct ScriptEyes(VecDeque<Result<Look, EyesError>>);

impl Eyes for ScriptEyes {
    fn look(&mut self) -> Result<Look, EyesError> {
        self.0.pop_front().unwrap_or(Err(EyesError::NoFrame))
    }
}

#[derive(Default)]
struct Log {
    moves: Vec<MotorCommand>,
    offs: usize,
    estops: usize,
}

struct RecDriver {
    log: Rc<RefCell<Log>>,
    fail_at: Option<(usize, DriveError)>,
}

impl ArmDriver for RecDriver {
    fn run_move(&mut self, cmd: &MotorCommand, _: GateToken) -> Result<MotorCommand, DriveError> {
        let mut l = self.log.borrow_mut();
        if self
            .fail_at
            .as_ref()
            .is_some_and(|(n, _)| l.moves.len() == *n)
        {
            l.moves.push(*cmd);
            if let Some((_, e)) = self.fail_at.take() {
                return Err(e);
            }
        }
        l.moves.push(*cmd);
        Ok(*cmd)
    }
    fn motors_off(&mut self) -> Result<(), DriveError> {
        self.log.borrow_mut().offs += 1;
        Ok(())
    }
    fn estop(&mut self) -> Result<(), DriveError> {
        self.log.borrow_mut().estops += 1;
        Ok(())
    }
}

/// Each reading of the clock is 10 ms after the last.
struct Tick(VirtualClock);
impl Clock for Tick {
    fn now_ms(&self) -> u64 {
        self.0.advance(10);
        self.0.now_ms()
    }
    fn sleep_ms(&self, ms: u64) {
        self.0.advance(ms)
    }
}

fn cfg() -> CellConfig {
    CellConfig::default_cell().unwrap()
}

fn sighting(cfg: &CellConfig, class: usize, x: f64, y: f64, off_radial_deg: f64) -> Sighting {
    let m = ArmModel::from_config(cfg);
    Sighting {
        class,
        x_cm: x,
        y_cm: y,
        angle_rad: m.radial_dir_table(x, y) + off_radial_deg.to_radians(),
        center_px: [0.0, 0.0],
        score: 1.0,
    }
}

fn look(s: Vec<Sighting>) -> Result<Look, EyesError> {
    Ok(Look {
        sightings: s,
        ..Look::default()
    })
}

fn make(
    looks: Vec<Result<Look, EyesError>>,
    fail_at: Option<(usize, DriveError)>,
) -> (Cycle<ScriptEyes, RecDriver, Tick>, Rc<RefCell<Log>>) {
    make_with(&cfg(), looks, fail_at)
}

fn make_with(
    c: &CellConfig,
    looks: Vec<Result<Look, EyesError>>,
    fail_at: Option<(usize, DriveError)>,
) -> (Cycle<ScriptEyes, RecDriver, Tick>, Rc<RefCell<Log>>) {
    let log = Rc::new(RefCell::new(Log::default()));
    let cy = Cycle::new(
        c,
        ScriptEyes(looks.into()),
        RecDriver {
            log: log.clone(),
            fail_at,
        },
        Tick(VirtualClock::new()),
    );
    (cy, log)
}

#[test]
fn a_good_cycle_picks_places_and_comes_home() {
    let c = cfg();
    let a = sighting(&c, 0, 13.0, 10.0, 5.0);
    let placed = sighting(&c, 0, c.place_cm[0] + 0.3, c.place_cm[1], 0.0);
    let (mut cy, log) = make(
        vec![look(vec![a.clone()]), look(vec![]), look(vec![placed])],
        None,
    );
    cy.confirm_home();
    let r = cy.run_cycle();
    assert_eq!(r.outcome, Outcome::Success, "{:?}", r.message);
    assert_eq!(r.target.as_ref().map(|t| t.class), Some(0));
    assert_eq!(cy.state(), CellState::Ready);
    assert!(r.moves >= 9, "{}", r.moves);
    assert_eq!(log.borrow().moves.len(), r.moves);
    // dead reckoning is back at home
    let home = c.home.to_array();
    let pose = cy.pose().unwrap().joints.to_array();
    for i in 0..5 {
        assert!((home[i] - pose[i]).abs() < 1e-3, "motor {i}");
    }
    assert!(r.timings.picking_ms > 0.0 && r.timings.complete_ms >= r.timings.pick_and_place_ms);
    // the least arm time of the pick and place: seconds of it, and no more
    // than the moves it took (each leg planned with the same model runs at
    // least its slowest motor's lag and travel)
    let bound = r
        .timings
        .lower_bound_ms
        .expect("a planned cycle has a bound");
    assert!(bound > 1000.0, "{bound}");
    assert!(
        bound <= r.timings.motion_arm_ms,
        "{bound} ms over {} ms of moves",
        r.timings.motion_arm_ms
    );
}

#[test]
fn nothing_is_sent_before_home_is_confirmed() {
    let c = cfg();
    let (mut cy, log) = make(vec![look(vec![sighting(&c, 0, 13.0, 10.0, 0.0)])], None);
    let r = cy.run_cycle();
    assert_ne!(r.outcome, Outcome::Success);
    assert!(log.borrow().moves.is_empty());
}

#[test]
fn infeasible_and_unreachable_objects_are_left_alone() {
    let c = cfg();
    let bad_angle = sighting(&c, 0, 13.0, 10.0, 70.0);
    let too_far = sighting(&c, 1, 1.0, 19.0, 0.0); // nearest-first puts it last
    let good = sighting(&c, 2, 22.0, 12.0, 0.0);
    let placed = sighting(&c, 2, c.place_cm[0], c.place_cm[1], 0.0);
    let (mut cy, _) = make(
        vec![
            look(vec![bad_angle, too_far, good.clone()]),
            look(vec![]),
            look(vec![placed]),
        ],
        None,
    );
    cy.confirm_home();
    let r = cy.run_cycle();
    assert_eq!(r.outcome, Outcome::Success, "{:?}", r.message);
    assert_eq!(r.target.unwrap().class, 2);
    assert_eq!(r.skipped.len(), 1, "{:?}", r.skipped);
    assert_eq!(r.skipped[0].1, SkipReason::GraspInfeasible);
}

#[test]
fn only_unreachable_objects_end_the_cycle_without_motion() {
    let c = cfg();
    let too_far = sighting(&c, 1, 1.0, 19.0, 0.0);
    let (mut cy, log) = make(vec![look(vec![too_far])], None);
    cy.confirm_home();
    let r = cy.run_cycle();
    assert_eq!(r.outcome, Outcome::NothingPickable);
    assert_eq!(r.skipped.len(), 1);
    assert_eq!(r.skipped[0].1, SkipReason::OutOfReach);
    assert!(log.borrow().moves.is_empty());
}

#[test]
fn no_object_ends_without_motion() {
    let (mut cy, log) = make(vec![look(vec![])], None);
    cy.confirm_home();
    let r = cy.run_cycle();
    assert_eq!(r.outcome, Outcome::NoObject);
    assert!(log.borrow().moves.is_empty());
    assert_eq!(r.timings.lower_bound_ms, None, "nothing planned, no bound");
}

#[test]
fn a_link_fault_stops_everything_and_needs_home() {
    let c = cfg();
    let a = sighting(&c, 0, 13.0, 10.0, 0.0);
    let (mut cy, log) = make(
        vec![look(vec![a.clone()]), look(vec![a.clone()])],
        Some((
            2,
            DriveError::LinkFault(LinkError::LinkFault {
                port: "/dev/ttyUSB0".into(),
                verb: "MOVE",
                retries: 5,
                last_nak: None,
            }),
        )),
    );
    cy.confirm_home();
    let r = cy.run_cycle();
    assert_eq!(r.outcome, Outcome::LinkFault);
    assert!(r.message.unwrap().contains("/dev/ttyUSB0"));
    assert_eq!(log.borrow().moves.len(), 3, "no move after the failing one");
    assert!(log.borrow().offs >= 1, "motors off");
    assert!(cy.pose().is_none());
    // a new cycle without re-homing sends nothing
    let r2 = cy.run_cycle();
    assert_ne!(r2.outcome, Outcome::Success);
    assert_eq!(log.borrow().moves.len(), 3);
}

#[test]
fn device_reset_and_estop_end_the_cycle_with_their_outcome() {
    let c = cfg();
    let a = sighting(&c, 0, 13.0, 10.0, 0.0);
    for (err, outcome) in [
        (
            DriveError::DeviceReset { port: "p".into() },
            Outcome::DeviceReset,
        ),
        (DriveError::Watchdog { port: "p".into() }, Outcome::Watchdog),
        (DriveError::EStop { port: "p".into() }, Outcome::EStop),
    ] {
        let (mut cy, log) = make(vec![look(vec![a.clone()])], Some((1, err)));
        cy.confirm_home();
        let r = cy.run_cycle();
        assert_eq!(r.outcome, outcome);
        assert_eq!(log.borrow().moves.len(), 2);
        assert!(log.borrow().offs >= 1);
        if outcome == Outcome::EStop {
            assert_eq!(cy.state(), CellState::EStopped);
            assert!(log.borrow().estops >= 1);
        }
    }
}

#[test]
fn pick_not_confirmed_retries_once_then_gives_up() {
    let c = cfg();
    let a = sighting(&c, 0, 13.0, 10.0, 0.0);
    let b = sighting(&c, 0, 20.0, 6.0, 0.0);
    let still = |v: Vec<Sighting>| look(v);
    let (mut cy, log) = make(
        vec![
            still(vec![a.clone()]),            // cycle 1: a
            still(vec![a.clone()]),            // still there
            still(vec![a.clone()]),            // retry: look again
            still(vec![a.clone()]),            // still there again
            still(vec![a.clone(), b.clone()]), // cycle 2: b appears, a waits
            still(vec![a.clone()]),            // b picked
            still(vec![a.clone()]),            // ... but not placed
            still(vec![a.clone()]),            // cycle 3: a is all that is left: tried again
            still(vec![a.clone()]),
            still(vec![a.clone()]),
            still(vec![a.clone()]),
            still(vec![a.clone()]), // cycle 4: a failed two cycles: left alone
        ],
        None,
    );
    cy.confirm_home();
    let r = cy.run_cycle();
    assert_eq!(r.outcome, Outcome::PickNotConfirmed);
    assert_eq!(r.attempts, 2);
    assert_eq!(cy.state(), CellState::Ready);
    // while another part can be picked, the failed one waits
    let r2 = cy.run_cycle();
    let t2 = r2.target.clone().expect("a target");
    assert!((t2.x_cm - b.x_cm).abs() < 1e-9, "{t2:?}");
    // when it is all that is left it is tried once more ...
    let r3 = cy.run_cycle();
    assert_eq!(r3.outcome, Outcome::PickNotConfirmed, "{:?}", r3.message);
    assert!(r3.moves > 0);
    // ... and then left alone: it is seen, so the cycle ends as nothing
    // pickable, not nothing seen, and nothing moves
    let before = log.borrow().moves.len();
    let r4 = cy.run_cycle();
    assert_eq!(r4.outcome, Outcome::NothingPickable, "{:?}", r4.target);
    assert_eq!(r4.moves, 0);
    assert_eq!(log.borrow().moves.len(), before);
}

#[test]
fn place_is_confirmed_only_by_a_new_object_at_the_place_spot() {
    let c = cfg();
    let a = sighting(&c, 0, 13.0, 10.0, 0.0);
    let old = sighting(&c, 0, c.place_cm[0], c.place_cm[1], 0.0);
    // an object of the class already lay at the place spot before the pick
    let (mut cy, _) = make(
        vec![
            look(vec![a.clone(), old.clone()]),
            look(vec![old.clone()]),
            look(vec![old.clone()]),
        ],
        None,
    );
    cy.confirm_home();
    let r = cy.run_cycle();
    assert_eq!(r.outcome, Outcome::PlaceNotConfirmed);
}

/// Scripted looks, and a gripper marker seen where the estimate expects it
/// plus `offset` (cm, table frame): an arm that is truly off by that much
/// until the cycle corrects its estimate.
struct MarkerEyes {
    looks: ScriptEyes,
    offset: Option<[f64; 2]>,
    asked: Vec<[f64; 3]>,
    /// the camera is gone when the marker is looked for
    camera_lost: bool,
    /// a second blob of the finger marker's colour, this far (cm) from
    /// where the finger marker is expected, is seen instead of it
    finger_off: Option<f64>,
}

impl MarkerEyes {
    fn new(looks: Vec<Result<Look, EyesError>>, offset: Option<[f64; 2]>) -> Self {
        MarkerEyes {
            looks: ScriptEyes(looks.into()),
            offset,
            asked: Vec::new(),
            camera_lost: false,
            finger_off: None,
        }
    }
}

/// A cycle with marker eyes, recording its moves in `log`.
fn marker_cell(
    c: &CellConfig,
    eyes: MarkerEyes,
    log: &Rc<RefCell<Log>>,
) -> Cycle<MarkerEyes, RecDriver, Tick> {
    Cycle::new(
        c,
        eyes,
        RecDriver {
            log: log.clone(),
            fail_at: None,
        },
        Tick(VirtualClock::new()),
    )
}

/// The camera of the fake cell: the ray from it through `p` (table cm).
fn ray_through(p: [f64; 3]) -> Ray {
    let o = [15.0, 5.0, 35.0];
    let d = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    Ray {
        origin_cm: o,
        dir: [d[0] / n, d[1] / n, d[2] / n],
        sd_rad: 1.0 / 560.0,
        range_cm: None,
    }
}

impl Eyes for MarkerEyes {
    fn look(&mut self) -> Result<Look, EyesError> {
        self.looks.look()
    }
    fn find_markers(
        &mut self,
        expect_cm: [f64; 3],
        finger_cm: Option<[f64; 3]>,
    ) -> Result<MarkerLook, EyesError> {
        self.asked.push(expect_cm);
        if self.camera_lost {
            return Err(EyesError::Camera(VisionError::Camera {
                device: "/dev/video0".into(),
                reason: "no frame".into(),
            }));
        }
        let Some(d) = self.offset else {
            return Ok(MarkerLook::default());
        };
        // the true arm is off by `d` until the first correction takes it out
        let k = if self.asked.len() == 1 { 1.0 } else { 0.0 };
        Ok(MarkerLook {
            gripper: Some(ray_through([
                expect_cm[0] + k * d[0],
                expect_cm[1] + k * d[1],
                expect_cm[2],
            ])),
            finger: self
                .finger_off
                .zip(finger_cm)
                .map(|(off, f)| ray_through([f[0] + off, f[1] - off, f[2]])),
        })
    }
}

fn marker_cycle(offset: Option<[f64; 2]>) -> (pickcell::cell::cycle::CycleReport, usize) {
    marker_cycle_with(offset, None)
}

fn marker_cycle_with(
    offset: Option<[f64; 2]>,
    finger_off: Option<f64>,
) -> (pickcell::cell::cycle::CycleReport, usize) {
    let c = cfg();
    let a = sighting(&c, 0, 18.0, 9.0, 0.0);
    let placed = sighting(&c, 0, c.place_cm[0] + 0.3, c.place_cm[1], 0.0);
    let log = Rc::new(RefCell::new(Log::default()));
    let mut eyes = MarkerEyes::new(
        vec![look(vec![a]), look(vec![]), look(vec![placed])],
        offset,
    );
    eyes.finger_off = finger_off;
    let mut cy = marker_cell(&c, eyes, &log);
    cy.confirm_home();
    let r = cy.run_cycle();
    assert_eq!(r.outcome, Outcome::Success, "{:?}", r.message);
    let n = cy.eyes().asked.len();
    (r, n)
}

#[test]
fn the_marker_where_expected_changes_nothing() {
    let (open, asked_open) = marker_cycle(None);
    assert_eq!(asked_open, 2, "one look above the part, one down at it");
    assert_eq!(open.marker_missed, 2);
    assert!(open.servo_cm.is_empty());
    let (r, asked) = marker_cycle(Some([0.0, 0.0]));
    assert_eq!(asked, 2);
    assert_eq!(r.marker_missed, 0);
    assert_eq!(r.servo_cm.len(), 2);
    // above the part the estimate is where the plan wants it; down at it
    // the fingers stopped on the table where the descent met it, a
    // millimetre or less from the pressed target's vertical: within
    // the tolerance, so no correction moves
    let tol = cfg().marker.servo_tolerance_cm;
    assert!(r.servo_cm[0] < 0.02, "{:?}", r.servo_cm);
    assert!(r.servo_cm.iter().all(|&d| d < tol), "{:?}", r.servo_cm);
    assert!((r.rate_factor - 1.0).abs() < 0.01, "{}", r.rate_factor);
    assert_eq!(r.moves, open.moves, "no correction moves");
    assert_eq!(r.corrections, [0, 0]);
}

#[test]
fn a_marker_seen_off_target_corrects_the_estimate_until_the_tip_is_on() {
    let (open, _) = marker_cycle(None);
    let (r, asked) = marker_cycle(Some([0.0, 1.0]));
    assert!(asked >= 3, "looked again after the correction: {asked}");
    assert!(r.servo_cm[0] > 0.3, "{:?}", r.servo_cm);
    let tol = cfg().marker.servo_tolerance_cm;
    assert!(
        r.servo_cm.last().is_some_and(|&d| d <= tol),
        "{:?}",
        r.servo_cm
    );
    assert!(r.moves > open.moves, "{} vs {}", r.moves, open.moves);
    // the correction was made above the part, and counted there
    assert!(r.corrections[0] >= 1, "{:?}", r.corrections);
}

#[test]
fn a_sighting_far_from_a_diverged_estimate_widens_it_and_is_then_taken() {
    // the arm is truly 5 cm from where the estimate has it: far outside its
    // covariance, so the first sighting is refused as it stands
    let (r, asked) = marker_cycle(Some([3.0, 4.0]));
    assert_eq!(r.sightings_refused, 1, "{r:?}");
    assert_eq!(r.estimate_widened, 1, "{r:?}");
    assert_eq!(r.marker_missed, 0);
    assert!(r.servo_cm[0] > 3.0, "{:?}", r.servo_cm);
    let tol = cfg().marker.servo_tolerance_cm;
    assert!(
        r.servo_cm.last().is_some_and(|&d| d <= tol),
        "{:?}",
        r.servo_cm
    );
    assert!(asked >= 3);
    // a small offset is inside the covariance: taken at once
    let (r, _) = marker_cycle(Some([0.3, 0.2]));
    assert_eq!((r.sightings_refused, r.estimate_widened), (0, 0));
}

#[test]
fn a_finger_blob_that_no_pose_explains_is_not_used() {
    // the finger marker's colour seen 8 cm from where it can be: even with
    // the estimate widened no pose puts both balls on their rays, so that
    // look does not correct the estimate (open loop), and it says so
    let (r, _) = marker_cycle_with(Some([0.0, 0.0]), Some(8.0));
    assert!(r.sightings_refused >= 1, "{r:?}");
    assert_eq!(r.estimate_widened, 0, "{r:?}");
    assert!(r.marker_missed >= 1, "{r:?}");
    assert!(r.servo_cm.is_empty(), "{:?}", r.servo_cm);
    // the same finger marker where it should be is used
    let (r, _) = marker_cycle_with(Some([0.0, 0.0]), Some(0.0));
    assert_eq!((r.sightings_refused, r.marker_missed), (0, 0), "{r:?}");
}

#[test]
fn a_marker_lost_for_every_look_runs_open_loop_and_grows_the_uncertainty() {
    let (open, asked) = marker_cycle(None);
    assert_eq!(asked, 2);
    assert_eq!(open.marker_missed, 2);
    let (seen, _) = marker_cycle(Some([0.0, 0.0]));
    let (o, s) = (open.grasp_sd.unwrap(), seen.grasp_sd.unwrap());
    // the closes are judged with the uncertainty the cell really had
    assert!(o.height_cm > s.height_cm, "{o:?} vs {s:?}");
    assert!(o.across_cm > 2.0 * s.across_cm, "{o:?} vs {s:?}");
}

#[test]
fn a_camera_lost_at_the_marker_look_homes_and_ends_the_cycle() {
    let c = cfg();
    let a = sighting(&c, 0, 18.0, 9.0, 0.0);
    let log = Rc::new(RefCell::new(Log::default()));
    let mut eyes = MarkerEyes::new(vec![look(vec![a])], Some([0.0, 0.0]));
    eyes.camera_lost = true;
    let mut cy = marker_cell(&c, eyes, &log);
    cy.confirm_home();
    let r = cy.run_cycle();
    assert_eq!(r.outcome, Outcome::CameraFailed, "{:?}", r.message);
    let msg = r.message.unwrap_or_default();
    assert!(
        msg.contains("gripper marker") && msg.contains("/dev/video0"),
        "{msg}"
    );
    // one look only: the descent to the part did not run blind
    assert_eq!(cy.eyes().asked.len(), 1);
    // it went home: the pose is still known, the cell is ready again
    assert_eq!(cy.state(), pickcell::cell::state::CellState::Ready);
    assert_eq!(log.borrow().estops, 0);
    let moves = log.borrow().moves.clone();
    assert!(!moves.is_empty());
}

/// Regression (issue 15, `--speed` above about 100 spoiled the dry run):
/// the speed factor scales the motors' run time only, never the host's work
/// between moves, so a cycle's arm time is the same at every speed.
#[test]
fn arm_time_does_not_scale_the_hosts_work_with_the_speed_factor() {
    let c = cfg();
    let run = |speed: f64| {
        let a = sighting(&c, 0, 13.0, 10.0, 5.0);
        let placed = sighting(&c, 0, c.place_cm[0] + 0.3, c.place_cm[1], 0.0);
        let (mut cy, log) = make(
            vec![look(vec![a.clone()]), look(vec![]), look(vec![placed])],
            None,
        );
        cy.speed = speed;
        cy.confirm_home();
        let r = cy.run_cycle();
        assert_eq!(r.outcome, Outcome::Success, "{:?}", r.message);
        let motors: f64 = log
            .borrow()
            .moves
            .iter()
            .map(|m| {
                m.iter()
                    .map(|v| f64::from(v.unsigned_abs()))
                    .fold(0.0, f64::max)
            })
            .sum();
        (r.timings, motors)
    };
    let (slow, motors) = run(1.0);
    let (fast, motors_fast) = run(100.0);
    assert_eq!(motors, motors_fast, "the same moves at both speeds");
    // every clock reading of this fake host takes 10 ms: the motion phases
    // hold the motors' time and little more
    assert!(slow.pick_and_place_ms >= motors, "{slow:?} vs {motors}");
    for t in [slow, fast] {
        assert!(
            (t.complete_ms - slow.complete_ms).abs() <= 0.01 * slow.complete_ms,
            "complete {} ms at speed 100 against {} ms at speed 1",
            fast.complete_ms,
            slow.complete_ms
        );
        assert!(
            (t.picking_ms - slow.picking_ms).abs() <= 0.01 * slow.picking_ms,
            "picking {} ms at speed 100 against {} ms at speed 1",
            fast.picking_ms,
            slow.picking_ms
        );
    }
}

/// `quickest` takes the part the motors reach soonest from home, `nearest`
/// the one nearest the base: from home (base at 90 deg, pointing toward
/// -x), the approach over a part at (7, 8) is 4.8 s of motor time away
/// (the base turns 56 deg), over one at (16, 8), 2.4 cm nearer the base,
/// 8 s (95 deg).
#[test]
fn the_quickest_policy_picks_by_motor_time_from_where_the_arm_is() {
    let mut c = cfg();
    let near_base = sighting(&c, 0, 16.0, 8.0, 0.0);
    let near_in_time = sighting(&c, 0, 7.0, 8.0, 0.0);
    let chosen = |c: &CellConfig| {
        let (mut cy, _) = make_with(
            c,
            vec![look(vec![near_base.clone(), near_in_time.clone()])],
            None,
        );
        cy.confirm_home();
        let r = cy.run_cycle();
        let t = r.target.expect("a part was chosen");
        (t.x_cm, t.y_cm)
    };
    assert_eq!(chosen(&c), (16.0, 8.0), "nearest to the base");
    c.cycle.policy = pickcell::config::PickPolicy::Quickest;
    assert_eq!(chosen(&c), (7.0, 8.0), "soonest in motor time");
}

/// Scripted eyes with a calibrated camera: the cycle can cast the arm's
/// silhouette and looks with the arm over the table.
struct CameraEyes(ScriptEyes, [f64; 3]);

impl Eyes for CameraEyes {
    fn look(&mut self) -> Result<Look, EyesError> {
        self.0.look()
    }
    fn camera_centre_cm(&self) -> Option<[f64; 3]> {
        Some(self.1)
    }
}

/// A cell whose scripted eyes have the shipped calibration's camera.
fn camera_cell(
    c: &CellConfig,
    looks: Vec<Result<Look, EyesError>>,
) -> (Cycle<CameraEyes, RecDriver, Tick>, Rc<RefCell<Log>>) {
    let map = pickcell::vision::calibration::TableMap::from_config(c, std::path::Path::new("/"))
        .expect("the shipped calibration");
    let log = Rc::new(RefCell::new(Log::default()));
    let cy = Cycle::new(
        c,
        CameraEyes(ScriptEyes(looks.into()), map.camera_centre_cm()),
        RecDriver {
            log: log.clone(),
            fail_at: None,
        },
        Tick(VirtualClock::new()),
    );
    (cy, log)
}

fn joints_close(a: &pickcell::arm::Joints, b: &pickcell::arm::Joints) -> bool {
    let (a, b) = (a.to_array(), b.to_array());
    (0..5).all(|i| (a[i] - b[i]).abs() < 1e-3)
}

#[test]
fn after_a_place_the_arm_goes_straight_to_the_next_part_and_home_only_at_the_end() {
    let c = cfg();
    let a = sighting(&c, 0, 13.0, 10.0, 5.0);
    let b = sighting(&c, 0, 20.0, 12.0, 0.0);
    let placed = sighting(&c, 0, c.place_cm[0] + 0.3, c.place_cm[1], 0.0);
    // under the gripper at b's approach the camera sees a part only in
    // part, and off: such a sighting must be left out
    let glimpse = sighting(&c, 0, 20.6, 12.4, 10.0);
    let looks = vec![
        // cycle 1: from home, both parts
        look(vec![a.clone(), b.clone()]),
        // the pick confirmed from above the place spot: a is gone
        look(vec![b.clone()]),
        // the place confirmed from b's approach: b hidden under the arm
        look(vec![placed.clone()]),
        // cycle 2, at b's approach: a glimpse of b under the gripper
        look(vec![glimpse]),
        look(vec![]),
        look(vec![placed.clone()]),
    ];
    let (mut cy, _) = camera_cell(&c, looks);
    cy.confirm_home();
    let r1 = cy.run_cycle();
    assert_eq!(r1.outcome, Outcome::Success, "{:?}", r1.message);
    assert_eq!(
        r1.target.as_ref().map(|t| (t.x_cm, t.y_cm)),
        Some((13.0, 10.0))
    );
    // the place went on to b's approach, not home
    let planner = pickcell::arm::grasp::GraspPlanner::from_config(&c);
    let b_plan = planner
        .plan_pick(
            &c.classes[0],
            &pickcell::arm::grasp::ObjectPose {
                x_cm: b.x_cm,
                y_cm: b.y_cm,
                angle_rad: b.angle_rad,
            },
        )
        .expect("b can be picked");
    let after1 = cy.pose().expect("pose known").joints;
    assert!(!joints_close(&after1, &c.home), "the arm went home");
    assert!(
        joints_close(&after1, &b_plan.approach),
        "{after1:?} is not b's approach {:?}",
        b_plan.approach
    );
    let r2 = cy.run_cycle();
    assert_eq!(r2.outcome, Outcome::Success, "{:?}", r2.message);
    // b as the first look saw it, not the glimpse under the gripper
    assert_eq!(
        r2.target.as_ref().map(|t| (t.x_cm, t.y_cm)),
        Some((20.0, 12.0))
    );
    // nothing else known: the last place went home
    assert!(joints_close(&cy.pose().unwrap().joints, &c.home));
    assert!(cy.park().is_empty());
    assert_eq!(cy.state(), CellState::Ready);
}

#[test]
fn eyes_without_a_camera_model_look_only_from_home() {
    let c = cfg();
    let a = sighting(&c, 0, 13.0, 10.0, 5.0);
    let b = sighting(&c, 0, 20.0, 12.0, 0.0);
    let placed = sighting(&c, 0, c.place_cm[0] + 0.3, c.place_cm[1], 0.0);
    let (mut cy, _) = make(
        vec![look(vec![a, b.clone()]), look(vec![b]), look(vec![placed])],
        None,
    );
    cy.confirm_home();
    assert_eq!(cy.run_cycle().outcome, Outcome::Success);
    assert!(joints_close(&cy.pose().unwrap().joints, &c.home));
}

#[test]
fn the_session_ends_at_home() {
    let c = cfg();
    let a = sighting(&c, 0, 13.0, 10.0, 5.0);
    let b = sighting(&c, 0, 20.0, 12.0, 0.0);
    let placed = sighting(&c, 0, c.place_cm[0] + 0.3, c.place_cm[1], 0.0);
    let looks = vec![look(vec![a, b.clone()]), look(vec![b]), look(vec![placed])];
    let (mut cy, log) = camera_cell(&c, looks);
    cy.confirm_home();
    assert_eq!(cy.run_cycle().outcome, Outcome::Success);
    assert!(!joints_close(&cy.pose().unwrap().joints, &c.home));
    let moves = log.borrow().moves.len();
    assert!(cy.park().is_empty());
    assert!(log.borrow().moves.len() > moves, "park sent no move");
    assert!(joints_close(&cy.pose().unwrap().joints, &c.home));
    assert_eq!(cy.state(), CellState::Ready);
}

#[test]
fn with_base_same_side_the_base_goes_past_an_approach_it_would_reach_clockwise() {
    let run = |side_deg: f64| {
        let mut c = cfg();
        c.cycle.base_same_side_deg = side_deg;
        // from home (base 90 deg) to a part in front of the arm the base
        // turns clockwise
        let a = sighting(&c, 0, 15.0, 10.0, 0.0);
        let placed = sighting(&c, 0, c.place_cm[0] + 0.3, c.place_cm[1], 0.0);
        let (mut cy, log) = make_with(
            &c,
            vec![look(vec![a]), look(vec![]), look(vec![placed])],
            None,
        );
        cy.confirm_home();
        let r = cy.run_cycle();
        assert_eq!(r.outcome, Outcome::Success, "{:?}", r.message);
        let base: Vec<i32> = log.borrow().moves.iter().map(|m| m[0]).collect();
        (r, base)
    };
    let (off, base_off) = run(0.0);
    let (on, base_on) = run(4.0);
    assert!(on.moves > off.moves, "{} vs {}", on.moves, off.moves);
    // off: the base turns clockwise (-) to the part and arrives so; on: it
    // turns out clockwise and comes back counter-clockwise (+) after
    let first_turn = |b: &[i32]| *b.iter().find(|&&ms| ms != 0).expect("the base turned");
    assert!(first_turn(&base_off) < 0);
    let first_ccw = base_on.iter().position(|&ms| ms > 0).expect("a turn back");
    let first_cw = base_on.iter().position(|&ms| ms < 0).expect("the turn out");
    assert!(first_cw < first_ccw, "{base_on:?}");
}

#[test]
fn no_straight_on_to_the_next_part_through_a_keep_out_zone() {
    use pickcell::domain::{Keepout, Range};
    let mut c = cfg();
    // a post between the place spot and b: the way from the place's lift to
    // b's approach sweeps through it, the pick of a and its place do not
    c.workspace.keepout.push(Keepout {
        name: "post".into(),
        x_cm: Range {
            min: 14.0,
            max: 16.0,
        },
        y_cm: Range {
            min: 3.0,
            max: 13.0,
        },
        z_cm: Range {
            min: 0.0,
            max: 40.0,
        },
    });
    let a = sighting(&c, 0, 13.0, 10.0, 5.0);
    let b = sighting(&c, 0, 20.0, 12.0, 0.0);
    let placed = sighting(&c, 0, c.place_cm[0] + 0.3, c.place_cm[1], 0.0);
    let (mut cy, log) = camera_cell(
        &c,
        vec![look(vec![a, b.clone()]), look(vec![b]), look(vec![placed])],
    );
    cy.confirm_home();
    let r = cy.run_cycle();
    // the place went home instead: the cycle is not lost to a refused move
    assert_eq!(r.outcome, Outcome::Success, "{:?}", r.message);
    assert!(joints_close(&cy.pose().unwrap().joints, &c.home));
    assert_eq!(log.borrow().offs, 0, "the gate refused a move");
}

#[test]
fn the_operator_chooses_the_classes_and_the_next_part() {
    let c = cfg();
    // the nearest to the base is taken first by the shipped policy
    // the base stands at (15, -4) cm
    let near = sighting(&c, 0, 17.0, 4.0, 5.0);
    let far = sighting(&c, 1, 13.0, 10.0, 5.0);
    let chosen = |setup: &dyn Fn(&mut Cycle<ScriptEyes, RecDriver, Tick>)| {
        let (mut cy, _) = make(vec![look(vec![near.clone(), far.clone()])], None);
        cy.confirm_home();
        setup(&mut cy);
        let r = cy.run_cycle();
        (r.target.map(|t| (t.class, t.x_cm, t.y_cm)), cy.preferred())
    };
    let (t, _) = chosen(&|_| {});
    assert_eq!(t, Some((0, 17.0, 4.0)));
    // a click beside the far part names it, and is forgotten once taken
    let (t, left) = chosen(&|cy| cy.prefer_next(Some([12.0, 9.0])));
    assert_eq!(t, Some((1, 13.0, 10.0)));
    assert_eq!(left, None);
    // a click on nothing changes nothing, and stays asked for
    let (t, left) = chosen(&|cy| cy.prefer_next(Some([5.0, 20.0])));
    assert_eq!(t, Some((0, 17.0, 4.0)));
    assert_eq!(left, Some([5.0, 20.0]));
    // only the far part's class: the near part is left on the table
    let (t, _) = chosen(&|cy| cy.select_classes(Some(vec![1])));
    assert_eq!(t, Some((1, 13.0, 10.0)));
    // a class that is not on the table: nothing to take, nothing moves
    let (mut cy, log) = make(vec![look(vec![near.clone(), far.clone()])], None);
    cy.confirm_home();
    cy.select_classes(Some(vec![2]));
    let r = cy.run_cycle();
    assert!(r.target.is_none(), "{:?}", r.target);
    assert_eq!(log.borrow().moves.len(), 0);
}
