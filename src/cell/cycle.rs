//! The pick cycle executor: carries out the state machine's actions with the
//! cell's parts and feeds back what happened.
//!
//!   capture -> locate -> table cm -> choose -> grasp feasibility -> IK for
//!   approach, grasp, lift, place -> motor plan -> execute -> confirm the pick
//!   by vision -> place -> on to the next part's approach (home when there is
//!   none) -> confirm the place by vision
//!
//! The arm goes home only where a session starts and ends, after a failure
//! and when there is nothing to take. Every look at the table leaves out what
//! the arm, where the estimate has it, may hide ([`super::arm_view`]), and
//! keeps the parts an earlier look saw where the arm hides the table now
//! (the part under the gripper at the next approach among them).
//!
//! The parts are behind two small traits so the same executor runs against
//! the real camera and device, the simulated ones, or test fakes:
//! [`Eyes`] (capture + localize + pixel -> table cm) and [`ArmDriver`] (run one
//! MOVE and report the ms each motor actually ran). Time comes from a
//! [`Clock`]; nothing here sleeps.

use serde::Serialize;

use super::arm_view::ArmSilhouette;
use super::gate::{GateError, MotionGate};
pub use super::ports::{ArmDriver, DriveError, Eyes, EyesError, Look, MarkerLook, Sighting};
use super::servo::{self, MarkerOutcome};
use super::state::{Action, CellState, Event, Motion, Outcome, SkipReason, step};
use crate::arm::estimate::{PoseEstimate, Prior, TipSd};
use crate::arm::grasp::{GraspError, GraspPlan, GraspPlanner, ObjectPose, across_cm};
use crate::arm::motion::{JointState, MotionError, MotorCommand, MotorModel, PlanMode};
use crate::arm::{ArmModel, Joints, path};
use crate::config::{CellConfig, PickPolicy};
use crate::link::clock::Clock;

/// Phase times of one cycle (ms), as the SIFT paper's Table 2 columns.
/// Motion phases are in arm time: the motors' own run time as the device
/// reported it, plus the host's and the link's time at the wall clock (on
/// real hardware, where the speed factor is 1, that is the wall time). The
/// simulator's speed factor scales only the motors, never the host's work.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct CycleTimings {
    /// localization: descriptor (or network) time of the first look
    pub descriptors_ms: f64,
    /// localization: matching (or decoding) time of the first look
    pub matching_ms: f64,
    /// object recognition: the whole first look (capture, locate, map)
    pub recognition_ms: f64,
    /// the pick motion (approach, grasp, lift, carry)
    pub picking_ms: f64,
    /// the place motion (descend, release, lift, and on to the next part's
    /// approach, or home)
    pub placing_ms: f64,
    /// picking + placing
    pub pick_and_place_ms: f64,
    /// the whole cycle, looks, motions and confirmations included (motions
    /// in arm time)
    pub complete_ms: f64,
    /// wall time spent in MOVEs (homing included)
    pub motion_wall_ms: f64,
    /// the same MOVEs in arm time: the longest motor's reported run time,
    /// plus the wall time around it (link, heartbeat)
    pub motion_arm_ms: f64,
    /// the least arm time the pick and place could take (ms): from where
    /// the cycle found the arm through the pick's and the place's poses to
    /// the lift off the place, and on to the next part's approach where the
    /// cycle went straight there, every leg with all motors at once at the
    /// calibrated rates and their start lags ([`MotorModel::least_path_ms`]);
    /// a trip home is not counted, the next part need not wait for it.
    /// `None` when nothing was planned.
    pub lower_bound_ms: Option<f64>,
}

/// The result of one cycle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CycleReport {
    pub outcome: Outcome,
    /// the object chosen (last attempt), if any
    pub target: Option<Sighting>,
    /// objects left alone, with why
    pub skipped: Vec<(Sighting, SkipReason)>,
    pub attempts: u8,
    pub moves: usize,
    pub timings: CycleTimings,
    /// one line for the operator when something went wrong
    pub message: Option<String>,
    /// the tip's distance from its approach target as the marker showed it
    /// at each look of the last approach (cm); empty when open loop
    pub servo_cm: Vec<f64>,
    /// approaches at which the marker was not seen (ran open loop)
    pub marker_missed: u32,
    /// corrective moves the markers asked for: above the part, and down
    /// at it before the fingers close (every attempt of the cycle)
    pub corrections: [u32; 2],
    /// the motors' rate factor the cell used (1 = as calibrated)
    pub rate_factor: f64,
    /// where the last attempt meant the fingertips to close (table frame,
    /// cm): the part's centre at the grip height, as first planned
    pub grasp_point_cm: Option<[f64; 3]>,
    /// the estimate's own uncertainty of the tip as the fingers began to
    /// close (sd, cm, in the arm's frame at the grasp point)
    pub grasp_sd: Option<TipSd>,
    /// where the estimate put the tip at that moment (table cm)
    pub grasp_estimate_cm: Option<[f64; 3]>,
    /// marker sightings the estimate refused as too far from its prediction
    pub sightings_refused: u32,
    /// times the estimate was widened to find the pose again after a
    /// refused sighting
    pub estimate_widened: u32,
    /// each accepted marker look's normalized innovation squared per degree
    /// of freedom (about 1 on average for an honest filter; a real cell can
    /// watch it without knowing the truth)
    pub marker_nis: Vec<f64>,
}

/// The executor: owns the state machine's state and the pose estimate.
pub struct Cycle<E: Eyes, D: ArmDriver, S: Clock> {
    /// only the state machine changes it ([`Cycle::state`] reads it)
    state: CellState,
    /// the camera side; the executor's own (a test reads its fakes through
    /// [`Cycle::eyes`])
    eyes: E,
    /// reached only through the motion gate; a caller that must talk to the
    /// device between cycles (reset it after a fault) keeps its own handle
    driver: D,
    pub clock: S,
    /// every MOVE passes it ([`crate::cell::gate`])
    gate: MotionGate,
    planner: GraspPlanner,
    model: ArmModel,
    /// the motor model as calibrated; plans use it scaled by the estimate's
    /// rate factor ([`Self::motors`]: the battery sags as the cell works)
    calibrated: MotorModel,
    cfg: CellConfig,
    pub mode: PlanMode,
    /// simulator speed factor: arm time = wall time * speed
    pub speed: f64,
    /// the arm's pose: dead reckoning corrected by the markers; None when
    /// unknown
    estimate: Option<PoseEstimate>,
    // per-cycle scratch
    look: Option<Look>,
    chosen: Option<Sighting>,
    skipped: Vec<(Sighting, SkipReason)>,
    pick: Option<GraspPlan>,
    /// after the last look down at the part, the estimated pose the
    /// fingers close at (the plan's grip pose until then)
    grasp_aim: Option<Joints>,
    place: Option<GraspPlan>,
    /// objects of the chosen class near the place spot before the pick
    place_count_before: usize,
    /// objects whose pick failed in an earlier cycle
    failed: Vec<FailedPart>,
    /// the parts on the table as the looks so far have them: the last
    /// look's, an earlier one's where the arm hid the table from it, and
    /// one the last look missed in clear view ([`Remembered`])
    memory: Vec<Remembered>,
    /// where the place ends: the approach over the part the next cycle
    /// will take (`None`: home)
    exit: Option<Joints>,
    /// the part the place went on to: the next cycle takes it first
    next_part: Option<Sighting>,
    /// the operator's choice of what to pick ([`Cycle::select_classes`],
    /// [`Cycle::prefer_next`])
    selection: Selection,
    report: CycleReport,
    /// events queued by actions
    pending: Vec<Event>,
}

/// What the operator asked to pick (the console's choices).
#[derive(Debug, Clone, Default)]
struct Selection {
    /// only these classes (None: every class)
    classes: Option<Vec<usize>>,
    /// the part nearest this table point comes first, until a cycle has
    /// taken it
    prefer_cm: Option<[f64; 2]>,
}

/// A preferred point picks the part whose centre lies within this distance
/// of it (cm), so that a click beside a part still names it.
pub const PREFER_RADIUS_CM: f64 = 3.0;

/// Where the pick looks at the marker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ServoStage {
    /// above the part, before the descent
    Approach,
    /// down at the part, fingers open around it, before they close
    Grasp,
}

/// Whether a sighting is (probably) the part seen as `f` in an earlier look.
fn near_part(f: &Sighting, s: &Sighting) -> bool {
    f.class == s.class && (f.x_cm - s.x_cm).hypot(f.y_cm - s.y_cm) < FAILED_RADIUS_CM
}

/// Why a chosen object cannot be planned.
#[derive(Debug, thiserror::Error)]
enum PlanFailure {
    #[error(transparent)]
    Grasp(GraspError),
    #[error("no safe way to the approach: {0}")]
    Path(path::PathError),
}

/// An object whose pick failed is left alone while an object of its class is
/// seen within this distance of where it was (cm): a partly occluded part
/// can be located a little off.
pub const FAILED_RADIUS_CM: f64 = 2.0;

/// A part whose pick failed: left alone while other parts can be picked;
/// tried again when it is all that is left, until it has failed
/// [`FAILED_CYCLES`] cycles; forgotten once [`FAILED_MISSES`] looks in a
/// row miss it (the arm can hide a part from one look).
#[derive(Debug, Clone)]
struct FailedPart {
    seen: Sighting,
    /// looks in a row that did not see it
    misses: u8,
    /// cycles whose pick of it failed
    fails: u8,
}

/// A part in the table's memory.
#[derive(Debug, Clone)]
struct Remembered {
    seen: Sighting,
    /// looks in a row that had it in clear view and did not see it (a
    /// localizer misses a part now and then); dropped at
    /// [`MEMORY_MISSES`], and picked only while the last look saw it or
    /// the arm hid it
    misses: u8,
}

/// Looks in a row that must miss a part in clear view before the table's
/// memory forgets it.
pub const MEMORY_MISSES: u8 = 2;

/// Cycles whose pick of a part may fail before it is left alone for good
/// (each cycle tries it twice).
pub const FAILED_CYCLES: u8 = 2;

/// A descent onto the table stops this far above it (cm), over the part,
/// before the short press to the grip pose. The table stops the press
/// where the fingertips reach it; a press this short ends within a
/// millimetre or two of the hover's vertical, where one long descent,
/// whose joints do not run in proportion, arcs and stops up to a
/// centimetre or two short of the part.
pub const HOVER_CM: f64 = 0.7;

/// The place goes on to the next part's approach only when the arm there
/// stays this much clear (cm) of the part put down at the place spot: it
/// lands a little off the spot, and the estimate at the confirmation
/// differs a little from the plan.
pub const EXIT_CLEAR_CM: f64 = 1.0;

/// Where the arm at the next part's approach would hide the place spot, the
/// place goes on to that approach turned away from the place spot by up to
/// [`EXIT_TURNS`] steps of this (deg) at the base, before it gives up and
/// goes home.
pub const EXIT_TURN_DEG: f64 = 10.0;

/// Steps of [`EXIT_TURN_DEG`] tried.
pub const EXIT_TURNS: u32 = 4;

/// Looks in a row that must miss a failed object before it may be picked again.
pub const FAILED_MISSES: u8 = 3;

/// The poses of a pick and its place, in the order the arm takes them.
fn pick_and_place(pick: &GraspPlan, place: &GraspPlan) -> [Joints; 8] {
    [
        pick.approach,
        pick.at,
        pick.actuated,
        pick.lift,
        place.approach,
        place.at,
        place.actuated,
        place.lift,
    ]
}

fn blank_report() -> CycleReport {
    CycleReport {
        outcome: Outcome::Fault,
        target: None,
        skipped: Vec::new(),
        attempts: 0,
        moves: 0,
        timings: CycleTimings::default(),
        message: None,
        servo_cm: Vec::new(),
        marker_missed: 0,
        corrections: [0, 0],
        rate_factor: 1.0,
        grasp_point_cm: None,
        grasp_sd: None,
        grasp_estimate_cm: None,
        sightings_refused: 0,
        estimate_widened: 0,
        marker_nis: Vec::new(),
    }
}

impl<E: Eyes, D: ArmDriver, S: Clock> Cycle<E, D, S> {
    /// The state machine's state: only events fed to it change it.
    pub fn state(&self) -> CellState {
        self.state
    }

    /// The eyes the cycle looks with.
    pub fn eyes(&self) -> &E {
        &self.eyes
    }

    /// The eyes, to change what they will see (tests' fakes).
    pub fn eyes_mut(&mut self) -> &mut E {
        &mut self.eyes
    }

    fn now(&self) -> f64 {
        self.clock.now_ms() as f64
    }

    pub fn new(cfg: &CellConfig, eyes: E, driver: D, clock: S) -> Self {
        let motors = MotorModel::new(cfg.motors, cfg.limits);
        Cycle {
            state: CellState::WaitHome,
            eyes,
            driver,
            clock,
            gate: MotionGate::from_config(cfg),
            planner: GraspPlanner::from_config(cfg),
            model: ArmModel::from_config(cfg),
            calibrated: motors,
            cfg: cfg.clone(),
            mode: PlanMode::Concurrent,
            speed: 1.0,
            estimate: None,
            look: None,
            chosen: None,
            skipped: Vec::new(),
            pick: None,
            grasp_aim: None,
            place: None,
            place_count_before: 0,
            failed: Vec::new(),
            memory: Vec::new(),
            exit: None,
            next_part: None,
            selection: Selection::default(),
            report: blank_report(),
            pending: Vec::new(),
        }
    }

    /// Take only parts of these classes (indices into the config's
    /// classes; None: all), from the next choice on.
    pub fn select_classes(&mut self, classes: Option<Vec<usize>>) {
        self.selection.classes = classes;
    }

    /// Take the part nearest `at_cm` (within [`PREFER_RADIUS_CM`]) before
    /// any other, once; None forgets the choice.
    pub fn prefer_next(&mut self, at_cm: Option<[f64; 2]>) {
        self.selection.prefer_cm = at_cm;
    }

    /// The part the operator asked for, if one is still to be taken.
    pub fn preferred(&self) -> Option<[f64; 2]> {
        self.selection.prefer_cm
    }

    /// Replace the motor model (after `calibrate motors`).
    pub fn set_motor_model(&mut self, m: MotorModel) {
        self.calibrated = m;
        if let Some(e) = &mut self.estimate {
            e.rate_factor = 1.0;
        }
    }

    /// The dead-reckoned and corrected pose (None when unknown).
    pub fn pose(&self) -> Option<JointState> {
        self.estimate.map(|e| e.state)
    }

    /// All motors' rates relative to the calibrated model, as the estimate
    /// has them (1 when the pose is unknown).
    pub fn rate_factor(&self) -> f64 {
        self.estimate.map_or(1.0, |e| e.rate_factor)
    }

    /// The calibrated motors scaled by the estimate's rate factor: what
    /// every plan uses.
    fn motors(&self) -> MotorModel {
        self.calibrated.scaled(self.rate_factor())
    }

    /// The operator confirms the arm stands at home.
    pub fn confirm_home(&mut self) -> Vec<CycleReport> {
        self.feed(Event::HomeConfirmed)
    }

    /// The session is over: the arm goes home. Only from `Ready`: a cell
    /// that is faulted, e-stopped or waiting for home sends nothing. A
    /// report comes back only when the way home failed.
    pub fn park(&mut self) -> Vec<CycleReport> {
        if self.state != CellState::Ready {
            return Vec::new();
        }
        self.feed(Event::Park)
    }

    /// The operator cleared an e-stop (after RESET on the device).
    pub fn estop_cleared(&mut self) -> Vec<CycleReport> {
        self.feed(Event::EStopCleared)
    }

    /// An emergency stop from outside (Ctrl-C).
    pub fn emergency_stop(&mut self) -> Vec<CycleReport> {
        self.feed(Event::EStop)
    }

    /// Run one cycle from `Ready` to its end; returns its report. From any
    /// other state the machine answers (a fault) and the report says so.
    pub fn run_cycle(&mut self) -> CycleReport {
        self.report = blank_report();
        self.skipped.clear();
        self.chosen = None;
        self.grasp_aim = None;
        self.exit = None;
        let t0 = self.now();
        let reports = self.feed(Event::StartCycle);
        let mut r = reports.into_iter().last().unwrap_or_else(|| {
            let mut r = blank_report();
            r.message = Some(format!("cell is in state {:?}, not ready", self.state));
            r
        });
        if r.timings.complete_ms == 0.0 {
            r.timings.complete_ms =
                self.now() - t0 + r.timings.motion_arm_ms - r.timings.motion_wall_ms;
        }
        self.record_report(&r);
        r
    }

    /// Feed one event and run actions until the machine waits again.
    /// Returns the reports of cycles that ended.
    fn feed(&mut self, first: Event) -> Vec<CycleReport> {
        let mut reports = Vec::new();
        self.pending.push(first);
        let cycle_t0 = self.now();
        while let Some(ev) = self.pending.pop() {
            let (next, actions) = step(self.state, ev);
            tracing::debug!(?ev, from = ?self.state, to = ?next, ?actions, "cell step");
            if crate::record::active() {
                let mut v = serde_json::json!({
                    "event": format!("{ev:?}"),
                    "from": format!("{:?}", self.state),
                    "to": format!("{next:?}"),
                });
                // what the cycle has chosen and planned so far, for a
                // console to draw while the cycle runs
                if let Some(c) = &self.chosen {
                    v["target_cm"] = serde_json::json!([c.x_cm, c.y_cm]);
                }
                if let Some(g) = self.report.grasp_point_cm {
                    v["grasp_point_cm"] = serde_json::json!(g);
                }
                crate::record::json(crate::record::Topic::State, &v);
            }
            self.state = next;
            for a in actions {
                if let Some(r) = self.act(a, cycle_t0) {
                    reports.push(r);
                }
            }
        }
        reports
    }

    /// The cycle's report to the flight recorder, with its class's name.
    fn record_report(&self, r: &CycleReport) {
        if !crate::record::active() {
            return;
        }
        let mut v = serde_json::to_value(r).unwrap_or_default();
        if let (Some(t), Some(obj)) = (&r.target, v.as_object_mut()) {
            let name = self.cfg.classes.get(t.class).map(|c| c.name.clone());
            obj.insert("class".into(), serde_json::json!(name));
        }
        crate::record::json(crate::record::Topic::Cycle, &v);
    }

    /// Carry out one action; may queue the next event.
    fn act(&mut self, a: Action, cycle_t0: f64) -> Option<CycleReport> {
        match a {
            Action::MotorsOff => {
                if let Err(e) = self.driver.motors_off() {
                    tracing::warn!("motors off: {e}");
                }
            }
            Action::SendEStop => {
                if let Err(e) = self.driver.estop() {
                    tracing::warn!("e-stop byte: {e}");
                }
            }
            Action::ForgetPose => self.estimate = None,
            Action::SetPoseHome => {
                let mut e = PoseEstimate::new(
                    JointState::at(self.cfg.home),
                    &Prior::at_home(),
                    self.cfg.limits,
                );
                // the battery has not changed with the operator's hands
                if let Some(old) = &self.estimate {
                    e.rate_factor = old.rate_factor;
                }
                servo::record_pose(&e, "home");
                self.estimate = Some(e);
            }
            Action::ClearSkips => {
                self.skipped.clear();
                self.report.attempts += 1;
            }
            Action::CaptureFrame => {
                let t = self.now();
                match self.look_table() {
                    Ok((mut look, sil)) => {
                        // what may be picked: what this look saw, and what
                        // the arm hides from it
                        look.sightings = self
                            .memory
                            .iter()
                            .filter(|m| m.misses == 0 || self.hidden(sil.as_ref(), &m.seen))
                            .map(|m| m.seen.clone())
                            .collect();
                        if self.report.attempts == 1 {
                            self.report.timings.recognition_ms = self.now() - t;
                            self.report.timings.descriptors_ms = look.descriptors_ms;
                            self.report.timings.matching_ms = look.matching_ms;
                        }
                        // forget failed objects that are no longer there
                        for FailedPart {
                            seen: f, misses, ..
                        } in self.failed.iter_mut()
                        {
                            let seen = look.sightings.iter().any(|s| {
                                s.class == f.class
                                    && (s.x_cm - f.x_cm).hypot(s.y_cm - f.y_cm) < FAILED_RADIUS_CM
                            });
                            *misses = if seen { 0 } else { *misses + 1 };
                        }
                        self.failed.retain(|f| f.misses < FAILED_MISSES);
                        self.look = Some(look);
                        self.pending.push(Event::FrameCaptured);
                    }
                    Err(e) => {
                        self.report.message = Some(e.to_string());
                        self.pending.push(match e {
                            EyesError::Camera(_) | EyesError::NoFrame => Event::CaptureFailed,
                            EyesError::Localizer(_) | EyesError::MarkersOnly => {
                                Event::LocalizerFailed
                            }
                        });
                    }
                }
            }
            Action::Locate => {
                // parts seen outside the place zone: when all of them are
                // left alone (a failed pick) the cycle ends as nothing
                // pickable, not as nothing seen
                let n = self.look.as_ref().map_or(0, |l| {
                    l.sightings
                        .iter()
                        .filter(|s| self.outside_place_zone(s))
                        .count()
                });
                self.pending.push(Event::Located { count: n });
            }
            Action::ChooseObject => {
                let c = self.candidates();
                tracing::debug!(
                    failed = ?self.failed.iter().map(|f| (f.seen.class, f.seen.x_cm, f.seen.y_cm, f.misses, f.fails)).collect::<Vec<_>>(),
                    candidates = ?c.iter().map(|f| (f.class, f.x_cm, f.y_cm)).collect::<Vec<_>>(),
                    "choosing"
                );
                // the arm waited over this one; a second choice is free
                self.next_part = None;
                match c.into_iter().next() {
                    Some(s) => {
                        // the operator's choice is taken: it is not asked again
                        if let Some([x, y]) = self.selection.prefer_cm
                            && (s.x_cm - x).hypot(s.y_cm - y) <= PREFER_RADIUS_CM
                        {
                            self.selection.prefer_cm = None;
                        }
                        self.chosen = Some(s);
                        self.pending.push(Event::Chosen);
                    }
                    None => self.pending.push(Event::NoCandidate),
                }
            }
            Action::SkipChosen { reason } => {
                if let Some(s) = self.chosen.take() {
                    self.skipped.push((s, reason));
                }
            }
            Action::PlanChosen => self.plan_chosen(),
            Action::Execute(m) => {
                let t = self.now();
                let before = self.report.timings;
                let r = self.execute(m);
                let wall = self.now() - t;
                let after = self.report.timings;
                // looks and planning at the wall clock, moves in arm time
                let dt = wall - (after.motion_wall_ms - before.motion_wall_ms)
                    + (after.motion_arm_ms - before.motion_arm_ms);
                match m {
                    Motion::Pick => self.report.timings.picking_ms += dt,
                    Motion::Place => self.report.timings.placing_ms += dt,
                    Motion::Home => {}
                }
                match r {
                    Ok(()) => self.pending.push(Event::MotionDone),
                    Err(ev) => self.pending.push(ev),
                }
            }
            Action::ConfirmPick => self.confirm_pick(),
            Action::ConfirmPlace => self.confirm_place(),
            Action::EndCycle(outcome) => {
                let mut r = std::mem::replace(&mut self.report, blank_report());
                r.outcome = outcome;
                if outcome == Outcome::Success {
                    r.message = None;
                }
                if matches!(outcome, Outcome::PickNotConfirmed | Outcome::PathRefused)
                    && let Some(c) = &self.chosen
                {
                    match self.failed.iter_mut().find(|f| near_part(&f.seen, c)) {
                        Some(f) => {
                            f.fails = f.fails.saturating_add(1);
                            f.misses = 0;
                            f.seen = c.clone();
                        }
                        None => self.failed.push(FailedPart {
                            seen: c.clone(),
                            misses: 0,
                            fails: 1,
                        }),
                    }
                }
                r.target = self.chosen.clone();
                r.skipped = self.skipped.clone();
                r.rate_factor = self.rate_factor();
                r.timings.pick_and_place_ms = r.timings.picking_ms + r.timings.placing_ms;
                r.timings.complete_ms =
                    self.now() - cycle_t0 + r.timings.motion_arm_ms - r.timings.motion_wall_ms;
                return Some(r);
            }
        }
        None
    }

    /// Whether a sighting lies outside the place zone (the bin is not picked).
    fn outside_place_zone(&self, s: &Sighting) -> bool {
        let [px, py] = self.cfg.place_cm;
        (s.x_cm - px).hypot(s.y_cm - py) > self.cfg.cycle.place_zone_cm
    }

    /// Sightings that may be picked: not in the place zone, not left alone
    /// this cycle, ordered by the configured policy.
    /// The part the last place went on to comes first: the arm waits over
    /// it.
    fn candidates(&self) -> Vec<Sighting> {
        let Some(look) = &self.look else {
            return Vec::new();
        };
        let mut v = self.in_order(&look.sightings);
        if let Some(n) = &self.next_part
            && let Some(i) = v.iter().position(|s| near_part(s, n))
        {
            let first = v.remove(i);
            v.insert(0, first);
        }
        self.preferred_first(&mut v);
        v
    }

    /// The part the operator asked for, if it is among `v`, to the front.
    fn preferred_first(&self, v: &mut Vec<Sighting>) {
        let Some([x, y]) = self.selection.prefer_cm else {
            return;
        };
        let d = |s: &Sighting| (s.x_cm - x).hypot(s.y_cm - y);
        if let Some((i, _)) = v
            .iter()
            .enumerate()
            .filter(|(_, s)| d(s) <= PREFER_RADIUS_CM)
            .min_by(|a, b| d(a.1).total_cmp(&d(b.1)))
        {
            let first = v.remove(i);
            v.insert(0, first);
        }
    }

    /// Of `sightings`, those that may be picked, ordered by the policy.
    fn in_order(&self, sightings: &[Sighting]) -> Vec<Sighting> {
        let open: Vec<&Sighting> = sightings
            .iter()
            .filter(|s| self.outside_place_zone(s))
            .filter(|s| {
                self.selection
                    .classes
                    .as_ref()
                    .is_none_or(|c| c.contains(&s.class))
            })
            .filter(|s| {
                let near = |k: &Sighting| {
                    k.class == s.class && (k.x_cm - s.x_cm).hypot(k.y_cm - s.y_cm) < 1.0
                };
                !self.skipped.iter().any(|(k, _)| near(k))
            })
            .collect();
        // parts whose pick failed wait until nothing else is left, and are
        // left alone for good after FAILED_CYCLES failed cycles
        let fresh = |s: &&&Sighting, max_fails: u8| {
            !self
                .failed
                .iter()
                .any(|f| f.fails >= max_fails && near_part(&f.seen, s))
        };
        let mut v: Vec<Sighting> = open
            .iter()
            .filter(|s| fresh(s, 1))
            .map(|s| (*s).clone())
            .collect();
        if v.is_empty() {
            v = open
                .iter()
                .filter(|s| fresh(s, FAILED_CYCLES))
                .map(|s| (*s).clone())
                .collect();
        }
        let bx = self.cfg.table.base_x_cm;
        let by = self.cfg.table.base_y_cm;
        let d = |s: &Sighting| (s.x_cm - bx).hypot(s.y_cm - by);
        match self.cfg.cycle.policy {
            PickPolicy::Nearest => v.sort_by(|a, b| d(a).total_cmp(&d(b))),
            PickPolicy::Class => {
                v.sort_by(|a, b| a.class.cmp(&b.class).then(d(a).total_cmp(&d(b))))
            }
            PickPolicy::Order => {}
            PickPolicy::Quickest => {
                let t: Vec<f64> = v.iter().map(|s| self.time_to_approach(s)).collect();
                let mut order: Vec<usize> = (0..v.len()).collect();
                order.sort_by(|&a, &b| t[a].total_cmp(&t[b]).then(d(&v[a]).total_cmp(&d(&v[b]))));
                v = order.into_iter().map(|i| v[i].clone()).collect();
            }
        }
        v
    }

    /// The least motor time (ms) from the believed pose to the approach
    /// over `s` ([`MotorModel::least_time_ms`]); infinite when there is no
    /// pose or no pick plan (such a part is tried last and left alone).
    fn time_to_approach(&self, s: &Sighting) -> f64 {
        let (Some(from), Some(class)) = (self.pose(), self.cfg.classes.get(s.class)) else {
            return f64::INFINITY;
        };
        let pose = ObjectPose {
            x_cm: s.x_cm,
            y_cm: s.y_cm,
            angle_rad: s.angle_rad,
        };
        match self.planner.plan_pick(class, &pose) {
            Ok(plan) => self.motors().least_time_ms(&from.joints, &plan.approach),
            Err(_) => f64::INFINITY,
        }
    }

    /// The arm's silhouette on the table at `j` ([`ArmSilhouette`]); `None`
    /// where the eyes have no camera model or the arm cannot be cast.
    fn silhouette(&self, j: &Joints) -> Option<ArmSilhouette> {
        ArmSilhouette::new(&self.model, j, self.eyes.camera_centre_cm()?)
    }

    /// The radius of a part's footprint (cm): half its diagonal.
    fn part_radius(&self, s: &Sighting) -> f64 {
        self.cfg
            .classes
            .get(s.class)
            .map_or(0.0, |c| c.length_cm.hypot(c.width_cm) / 2.0)
    }

    /// Whether the arm, where the estimate has it, may hide the part seen
    /// as `s`. Where the cell cannot tell (no camera model: eyes that look
    /// only from home) nothing is hidden.
    fn hidden(&self, sil: Option<&ArmSilhouette>, s: &Sighting) -> bool {
        sil.is_some_and(|sil| sil.covers([s.x_cm, s.y_cm], self.part_radius(s)))
    }

    /// One look at the table with the arm where it stands. Sightings the
    /// arm may cover are left out of it (a part partly hidden is located
    /// off); the table's memory takes the look's sightings, and keeps an
    /// earlier look's where the arm hides the table now or where this look
    /// missed it in clear view for fewer than [`MEMORY_MISSES`] looks.
    /// Returns the look (what this picture showed, clear of the arm) and
    /// the silhouette.
    fn look_table(&mut self) -> Result<(Look, Option<ArmSilhouette>), EyesError> {
        let mut look = self.eyes.look()?;
        let sil = self.pose().and_then(|p| self.silhouette(&p.joints));
        let seen = look.sightings.len();
        look.sightings.retain(|s| !self.hidden(sil.as_ref(), s));
        let mut memory: Vec<Remembered> = look
            .sightings
            .iter()
            .map(|s| Remembered {
                seen: s.clone(),
                misses: 0,
            })
            .collect();
        let mut kept = Vec::new();
        for m in &self.memory {
            if look.sightings.iter().any(|s| near_part(s, &m.seen)) {
                continue;
            }
            if self.hidden(sil.as_ref(), &m.seen) {
                kept.push((m.seen.x_cm, m.seen.y_cm));
                memory.push(m.clone());
            } else if m.misses + 1 < MEMORY_MISSES {
                memory.push(Remembered {
                    seen: m.seen.clone(),
                    misses: m.misses + 1,
                });
            }
        }
        if seen > look.sightings.len() || !kept.is_empty() {
            tracing::debug!(
                left_out = seen - look.sightings.len(),
                ?kept,
                "the arm hides part of the table: its sightings left out, earlier ones kept"
            );
        }
        self.memory = memory;
        Ok((look, sil))
    }

    /// Where the place goes on to: the approach over the part the next
    /// cycle will take (the first of the table's memory by the policy,
    /// this cycle's part left out), when its plan and the way there are
    /// clear and the arm there leaves the place spot in view for the
    /// place's confirmation; `None` (home) otherwise.
    fn choose_exit(&self) -> Option<(Sighting, Joints)> {
        let q = self.place?;
        let chosen = self.chosen.as_ref()?;
        let others: Vec<Sighting> = self
            .memory
            .iter()
            .filter(|m| !near_part(&m.seen, chosen))
            .map(|m| m.seen.clone())
            .collect();
        let next = self.in_order(&others).into_iter().next()?;
        let home = |why: &str| {
            tracing::debug!(
                x = next.x_cm,
                y = next.y_cm,
                "after the place: home, not the next part: {why}"
            );
            None
        };
        let Some(class) = self.cfg.classes.get(next.class) else {
            return home("no such class");
        };
        let pose = ObjectPose {
            x_cm: next.x_cm,
            y_cm: next.y_cm,
            angle_rad: next.angle_rad,
        };
        let plan = match self.planner.plan_pick(class, &pose) {
            Ok(p) => p,
            Err(e) => return home(&e.to_string()),
        };
        let from = JointState {
            joints: q.lift,
            ..self.pose()?
        };
        // the approach itself, else turned away from the place spot until
        // the arm there leaves it in view
        let away = if plan.approach.base_rad >= q.lift.base_rad {
            1.0
        } else {
            -1.0
        };
        let base = self.cfg.limits.rotary_rad[0];
        let limit = self.cfg.limits.rotary_rad[1].max;
        let motors = self.motors();
        let mut why = String::new();
        for k in 0..=EXIT_TURNS {
            let turn = away * f64::from(k) * EXIT_TURN_DEG.to_radians();
            let at = Joints {
                base_rad: plan.approach.base_rad + turn,
                ..plan.approach
            };
            if at.base_rad < base.min || at.base_rad > base.max {
                why = "no turn within the base's limits leaves the place spot in view".into();
                break;
            }
            let Some(sil) = self.silhouette(&at) else {
                why = "the arm there cannot be cast".into();
                continue;
            };
            // the part just placed, at the place spot, must be in clear view
            if sil.covers(self.cfg.place_cm, self.part_radius(chosen) + EXIT_CLEAR_CM) {
                why = "the arm there would hide the place spot".into();
                continue;
            }
            // the way there as it will run: legs that keep the tip off
            // the table, and every MOVE of them past the gate (a turned
            // pose may reach into a keep-out zone)
            let legs = path::legs_lifting_first(&self.model, &motors, &from, &at, self.mode, limit);
            if let Err(e) = legs.map_err(|e| e.to_string()).and_then(|legs| {
                self.gate
                    .check_legs(&from, &motors, &legs, self.mode)
                    .map_err(|e| e.to_string())
            }) {
                why = e;
                continue;
            }
            tracing::debug!(
                class = next.class,
                x = next.x_cm,
                y = next.y_cm,
                turn_deg = turn.to_degrees(),
                "after the place: straight on to the next part"
            );
            return Some((next, at));
        }
        home(&why)
    }

    fn count_near_place(&self, look: &Look, class: usize) -> usize {
        let [px, py] = self.cfg.place_cm;
        look.sightings
            .iter()
            .filter(|s| {
                s.class == class
                    && (s.x_cm - px).hypot(s.y_cm - py) <= self.cfg.cycle.place_confirm_cm
            })
            .count()
    }

    fn plan_chosen(&mut self) {
        let Some(s) = self.chosen.clone() else {
            self.pending.push(Event::NoCandidate);
            return;
        };
        let Some(class) = self.cfg.classes.get(s.class).cloned() else {
            self.pending.push(Event::Skipped {
                reason: SkipReason::OutOfReach,
            });
            return;
        };
        let pose = ObjectPose {
            x_cm: s.x_cm,
            y_cm: s.y_cm,
            angle_rad: s.angle_rad,
        };
        let planned = self
            .planner
            .plan_pick(&class, &pose)
            .and_then(|pick| Ok((pick, self.planner.plan_place(&class)?)));
        // every move of the pick and the place must keep the tip off the table
        let planned = planned
            .map_err(PlanFailure::Grasp)
            .and_then(|(pick, place)| {
                self.check_paths(&pick, &place).map_err(PlanFailure::Path)?;
                Ok((pick, place))
            });
        match planned {
            Ok((pick, place)) => {
                self.place_count_before = self
                    .look
                    .as_ref()
                    .map(|l| self.count_near_place(l, s.class))
                    .unwrap_or(0);
                self.report.grasp_point_cm = Some(pick.grip_point_cm);
                self.report.timings.lower_bound_ms = self.pose().map(|from| {
                    let mut path = vec![from.joints];
                    path.extend(pick_and_place(&pick, &place));
                    let m = self.motors();
                    tracing::debug!(
                        legs_s = ?path
                            .windows(2)
                            .map(|w| (m.least_time_ms(&w[0], &w[1]) / 100.0).round() / 10.0)
                            .collect::<Vec<_>>(),
                        "the least time of each leg: to the approach, down, close, lift, to the place, down, open, lift"
                    );
                    m.least_path_ms(&path)
                });
                self.pick = Some(pick);
                self.place = Some(place);
                self.pending.push(Event::Planned);
            }
            Err(e) => {
                let reason = match e {
                    PlanFailure::Grasp(
                        GraspError::AngleInfeasible { .. } | GraspError::TooWide { .. },
                    ) => SkipReason::GraspInfeasible,
                    PlanFailure::Grasp(
                        GraspError::OutsideWorkspace { .. } | GraspError::Unreachable { .. },
                    )
                    | PlanFailure::Path(_) => SkipReason::OutOfReach,
                };
                tracing::info!(class = %class.name, x = s.x_cm, y = s.y_cm, "left alone: {e}");
                self.pending.push(Event::Skipped { reason });
            }
        }
    }

    /// The whole pick and place, from the dead-reckoned pose, in legs that
    /// keep the tip off the table (what [`Self::move_to`] will run).
    fn check_paths(&self, pick: &GraspPlan, place: &GraspPlan) -> Result<(), path::PathError> {
        let Some(mut cur) = self.pose() else {
            return Ok(());
        };
        let mut points = pick_and_place(pick, place).to_vec();
        points.push(self.cfg.home);
        for target in &points {
            let motors = self.motors();
            for leg in path::legs(&self.model, &motors, &cur, target, self.mode)? {
                cur = motors.plan(&cur, &leg, self.mode)?.expected;
            }
        }
        Ok(())
    }

    fn waypoints(&self, m: Motion) -> Option<Vec<Joints>> {
        let home = self.cfg.home;
        Some(match m {
            Motion::Pick => {
                let p = self.pick?;
                let q = self.place?;
                let at = self.grasp_aim.unwrap_or(p.at);
                let actuated = Joints {
                    gripper_cm: p.actuated.gripper_cm,
                    ..at
                };
                vec![p.approach, at, actuated, p.lift, q.approach]
            }
            Motion::Place => {
                let q = self.place?;
                vec![q.at, q.actuated, q.lift, self.exit.unwrap_or(home)]
            }
            Motion::Home => vec![home],
        })
    }

    /// Count one MOVE's time: `wall` ms at the wall clock, in which the
    /// motors ran `ran` (as the device reported; `None` when the move
    /// failed, and its wall time is scaled by the speed factor instead).
    fn count_move_time(&mut self, wall: f64, ran: Option<&MotorCommand>) {
        let arm = match ran {
            Some(ran) => {
                let motors = ran
                    .iter()
                    .map(|m| f64::from(m.unsigned_abs()))
                    .fold(0.0, f64::max);
                (wall - motors / self.speed).max(0.0) + motors
            }
            None => wall * self.speed,
        };
        self.report.timings.motion_wall_ms += wall;
        self.report.timings.motion_arm_ms += arm;
    }

    /// Execute a motion; on failure returns the event for the machine. A
    /// pick stops at its approach to correct it with the gripper marker,
    /// then runs the rest of the (corrected) plan.
    fn execute(&mut self, m: Motion) -> Result<(), Event> {
        if m == Motion::Place {
            let exit = self.choose_exit();
            self.exit = exit.as_ref().map(|(_, j)| *j);
            self.next_part = exit.map(|(s, _)| s);
            if let (Some(exit), Some(q), Some(lb)) =
                (self.exit, self.place, self.report.timings.lower_bound_ms)
            {
                let leg = self.motors().least_time_ms(&q.lift, &exit);
                self.report.timings.lower_bound_ms = Some(lb + leg);
            }
        }
        let Some(points) = self.waypoints(m) else {
            self.report.message = Some(format!("{m:?}: nothing planned"));
            return Err(Event::MotionRefused);
        };
        if m == Motion::Pick && self.cfg.marker.servo_steps > 0 {
            self.approach_to(&points[0])?;
            self.report.servo_cm.clear();
            self.servo(ServoStage::Approach)?;
            if let Some(p) = self.pick {
                self.press_to(&p.at)?;
            }
            self.servo(ServoStage::Grasp)?;
            // the fingers close where the arm now stands: driving on to the
            // plan's grip pose, which the corrections left a little off,
            // would slide the fingertips along the table as they close
            if let Some(s) = self.pose() {
                self.grasp_aim = Some(s.joints);
            }
            if let (Some(e), Some(p)) = (&self.estimate, self.pick) {
                let at = [p.grip_point_cm[0], p.grip_point_cm[1]];
                self.report.grasp_sd = Some(e.tip_sd(&self.model, at));
                let t = self.model.tip_table(&e.joints());
                self.report.grasp_estimate_cm = Some([t.x, t.y, t.z]);
            }
            let rest = self.waypoints(m).unwrap_or_default();
            let last = rest.len().saturating_sub(1);
            for (i, target) in rest.iter().enumerate().skip(2) {
                if i == last {
                    // the carry, to the approach over the place spot
                    self.approach_to(target)?;
                } else {
                    self.move_to(target)?;
                }
            }
            return Ok(());
        }
        let last = points.len().saturating_sub(1);
        for (i, target) in points.iter().enumerate() {
            // the approaches: over the part and over the place spot (the
            // pick's first and last), and the next part's (the place's
            // last, where it goes straight on)
            let approach = match m {
                Motion::Pick => i == 0 || i == last,
                Motion::Place => i == last && self.exit.is_some(),
                Motion::Home => false,
            };
            if approach {
                self.approach_to(target)?;
            } else {
                self.move_to(target)?;
            }
        }
        Ok(())
    }

    /// To an approach pose with the base arriving counter-clockwise
    /// (`cell.base_same_side_deg`): where it would arrive turning the other
    /// way, or last turned that way and hardly turns now, it goes that far
    /// past the pose first. Only the base: the other joints carry the
    /// arm's weight, which takes up their play on one side anyway, and a
    /// shoulder or elbow past its pose would lower the fingers towards the
    /// parts.
    fn approach_to(&mut self, target: &Joints) -> Result<(), Event> {
        let side = self.cfg.cycle.base_same_side_deg.to_radians();
        if side > 0.0
            && let Some(pose) = self.pose()
        {
            let delta = target.base_rad - pose.joints.base_rad;
            let arrives_cw = if delta.abs() > 1e-3 {
                delta < 0.0
            } else {
                pose.last_dir[0] < 0
            };
            let past = Joints {
                base_rad: target.base_rad - side,
                ..*target
            };
            let base = self.cfg.limits.rotary_rad[0];
            if arrives_cw && past.base_rad >= base.min {
                tracing::trace!("the base goes past the approach to arrive counter-clockwise");
                self.move_to(&past)?;
            }
        }
        self.move_to(target)
    }

    /// Plan and run the moves from the estimated pose to `target`, in
    /// legs that keep the fingertips off the table ([`crate::arm::path`]);
    /// where the direct path would touch the table, the shoulder is raised
    /// first ([`path::legs_lifting_first`]).
    fn move_to(&mut self, target: &Joints) -> Result<(), Event> {
        let Some(pose) = self.pose() else {
            self.report.message = Some("the arm's pose is not known".into());
            return Err(Event::MotionRefused);
        };
        // the direct path, else one that raises the shoulder first
        let plan = |c: &Self, pose: &JointState| {
            path::legs_lifting_first(
                &c.model,
                &c.motors(),
                pose,
                target,
                c.mode,
                c.cfg.limits.rotary_rad[1].max,
            )
        };
        let legs = match plan(self, &pose) {
            Ok(l) => l,
            Err(first) => {
                // the estimate may be what puts the path into the table:
                // one look at the markers, and the path planned again
                tracing::info!("{first}: looking at the markers before giving up");
                let again = if self.observe_markers(0)? {
                    self.pose().map(|p| plan(self, &p))
                } else {
                    None
                };
                match again {
                    Some(Ok(l)) => l,
                    Some(Err(e)) => {
                        self.report.message = Some(e.to_string());
                        return Err(Event::MotionRefused);
                    }
                    None => {
                        self.report.message = Some(first.to_string());
                        return Err(Event::MotionRefused);
                    }
                }
            }
        };
        if legs.len() > 1 {
            tracing::debug!(
                legs = legs.len(),
                "move split to keep the tip off the table"
            );
        }
        for leg in &legs {
            self.run_leg(leg)?;
        }
        Ok(())
    }

    fn run_leg(&mut self, target: &Joints) -> Result<(), Event> {
        let Some(pose) = self.pose() else {
            self.report.message = Some("the arm's pose is not known".into());
            return Err(Event::MotionRefused);
        };
        let plan = match self.motors().plan(&pose, target, self.mode) {
            Ok(p) => p,
            Err(
                e @ (MotionError::TooLong { .. }
                | MotionError::OutOfLimits { .. }
                | MotionError::NotFinite { .. }),
            ) => {
                self.report.message = Some(e.to_string());
                return Err(Event::MotionRefused);
            }
        };
        let motors = self.motors();
        for cmd in &plan.moves {
            self.report.moves += 1;
            let t = self.now();
            let belief = self.pose();
            let result = self
                .gate
                .run(&mut self.driver, belief.as_ref(), &motors, cmd);
            self.count_move_time(self.now() - t, result.as_ref().ok());
            match result {
                Ok(ran) => {
                    if let Some(e) = &mut self.estimate {
                        if e.predict_on_table(&self.calibrated, &ran, &self.model) {
                            tracing::trace!("the move took the tip to the table: it stalled there");
                        }
                        tracing::trace!(
                            joints_deg = ?e.state.joints.to_deg_array().map(|v| (v * 10.0).round() / 10.0),
                            "dead-reckoned pose after the move"
                        );
                        servo::record_pose(e, "move");
                    }
                }
                Err(e) => {
                    self.report.message = Some(e.to_string());
                    return Err(match e {
                        GateError::Refused(_) => Event::MotionRefused,
                        GateError::Drive(
                            DriveError::LinkFault(_) | DriveError::Refused(_) | DriveError::Stopped,
                        ) => Event::LinkFault,
                        GateError::Drive(DriveError::DeviceReset { .. }) => Event::DeviceReset,
                        GateError::Drive(DriveError::Watchdog { .. }) => Event::Watchdog,
                        GateError::Drive(DriveError::EStop { .. }) => Event::EStop,
                    });
                }
            }
        }
        Ok(())
    }

    /// The pose [`HOVER_CM`] above the table over the grip pose `at`, at
    /// its pitch and opening; `None` when `at` is that high already or the
    /// hover is out of reach (the descent then goes straight to `at`).
    fn hover_over(&self, at: &Joints) -> Option<Joints> {
        let tip = self.model.tip_table(at);
        if tip.z >= HOVER_CM {
            return None;
        }
        let above = nalgebra::Point3::new(tip.x, tip.y, HOVER_CM);
        let s = self.model.ik_table(above, at.pitch_rad()).ok()?;
        Some(Joints {
            gripper_cm: at.gripper_cm,
            ..s.joints
        })
    }

    /// Down to the grip pose `at`: first to the hover over it, then the
    /// short press the table stops ([`HOVER_CM`]).
    fn press_to(&mut self, at: &Joints) -> Result<(), Event> {
        if let Some(h) = self.hover_over(at) {
            self.move_to(&h)?;
        }
        self.move_to(at)
    }

    /// Look at the markers at a stage of the pick (above the part, or down
    /// at it with the fingers open) and correct the estimate by what they
    /// show; while the estimated tip is farther than the tolerance from
    /// where this stage's plan puts it (or the pitch is off by more than
    /// [`servo::PITCH_TOLERANCE_RAD`]),
    /// move there from the corrected estimate and look again (at most
    /// `marker.servo_steps` corrections per stage). Down at the part a
    /// correction larger than the fingers' clearance across it lifts first,
    /// so no finger is dragged across the part. Markers not seen leave the
    /// estimate to dead reckoning (open loop), logged and counted.
    fn servo(&mut self, stage: ServoStage) -> Result<(), Event> {
        let (Some(chosen), Some(p)) = (self.chosen.clone(), self.pick) else {
            return Ok(());
        };
        let Some(class) = self.cfg.classes.get(chosen.class).cloned() else {
            return Ok(());
        };
        let mk = self.cfg.marker;
        let target = match stage {
            ServoStage::Approach => p.approach,
            ServoStage::Grasp => p.at,
        };
        for step in 0..=mk.servo_steps {
            if !self.observe_markers(step)? {
                return Ok(());
            }
            let Some(pose) = self.pose() else {
                return Ok(());
            };
            let (dist, across_off) = servo::pose_distance(
                &self.model,
                self.cfg.geometry.gripper_cm,
                &pose.joints,
                &target,
            );
            self.report.servo_cm.push(dist);
            tracing::debug!(
                ?stage,
                step,
                dist,
                across_off,
                pitch_off_deg = (pose.joints.pitch_rad() - target.pitch_rad()).to_degrees(),
                tip = ?self.model.tip_table(&pose.joints),
                "servo look"
            );
            if dist <= mk.servo_tolerance_cm || step == mk.servo_steps {
                return Ok(());
            }
            let k = match stage {
                ServoStage::Approach => 0,
                ServoStage::Grasp => 1,
            };
            self.report.corrections[k] += 1;
            if stage == ServoStage::Grasp {
                let across = across_cm(&class, p.deviation_rad);
                let clearance = (p.at.gripper_cm - across) / 2.0 * 0.8;
                if across_off > clearance {
                    // up first: a finger may stand on the part
                    self.move_to(&p.approach)?;
                }
                // up to the hover and pressed again
                self.press_to(&target)?;
                continue;
            }
            self.move_to(&target)?;
        }
        Ok(())
    }

    /// Take one picture of the markers and correct the estimate by what it
    /// shows ([`servo::correct_by_markers`]); whether it was corrected. A
    /// camera with no picture ends the pick (it could not be confirmed
    /// either); markers not seen or not used leave the look open loop,
    /// logged and counted.
    fn observe_markers(&mut self, step: u32) -> Result<bool, Event> {
        let Some(est) = &mut self.estimate else {
            return Ok(false);
        };
        let mk = self.cfg.marker;
        let expect = self.model.marker_table(&est.joints(), mk.offset_cm);
        let outcome = match servo::correct_by_markers(&mut self.eyes, &self.model, &mk, est) {
            Ok(o) => o,
            Err(e) if e.is_camera() => {
                self.report.message = Some(format!("gripper marker: {e}"));
                return Err(Event::CaptureFailed);
            }
            Err(e) => {
                tracing::warn!(step, "gripper marker: {e}: this look runs open loop");
                self.report.marker_missed += 1;
                return Ok(false);
            }
        };
        match outcome {
            MarkerOutcome::Corrected {
                update,
                balls,
                widened,
            } => {
                if widened {
                    tracing::warn!(
                        "the markers were far from the estimate: it was widened and found again"
                    );
                    self.report.sightings_refused += 1;
                    self.report.estimate_widened += 1;
                }
                self.report.marker_nis.push(update.nis / update.dof as f64);
                tracing::debug!(
                    step,
                    balls,
                    nis = update.nis,
                    residual_cm = update.residual_cm,
                    joints_deg = ?est.state.joints.to_deg_array().map(|v| (v * 10.0).round() / 10.0),
                    sd_deg = ?est.sd()[..4].iter().map(|v| (v.to_degrees() * 100.0).round() / 100.0).collect::<Vec<_>>(),
                    rate = est.rate_factor,
                    "estimate corrected by the markers"
                );
                Ok(true)
            }
            MarkerOutcome::NotSeen => {
                tracing::warn!(
                    step,
                    "gripper marker not seen (expected near ({:.1}, {:.1}, {:.1}) cm): this look runs open loop (set marker.servo_steps = 0 if no marker is fitted)",
                    expect[0],
                    expect[1],
                    expect[2]
                );
                self.report.marker_missed += 1;
                Ok(false)
            }
            MarkerOutcome::NotUsed { refused, why } => {
                tracing::warn!(
                    step,
                    "marker sighting not used: {why}: this look runs open loop"
                );
                if refused {
                    self.report.sightings_refused += 1;
                }
                self.report.marker_missed += 1;
                Ok(false)
            }
        }
    }

    fn confirm_pick(&mut self) {
        let Some(s) = self.chosen.clone() else {
            self.pending.push(Event::PickNotConfirmed);
            return;
        };
        match self.look_table() {
            Ok((look, sil)) => {
                let still_there = look.sightings.iter().any(|o| {
                    o.class == s.class
                        && (o.x_cm - s.x_cm).hypot(o.y_cm - s.y_cm)
                            <= self.cfg.cycle.pick_confirm_cm
                });
                if !still_there {
                    // the part is in the gripper: the table no longer has it
                    self.memory.retain(|m| !near_part(&m.seen, &s));
                    if self.hidden(sil.as_ref(), &s) {
                        tracing::info!(
                            "the arm hides the pick spot from the camera: the place's confirmation tells whether the part came"
                        );
                    }
                }
                self.pending.push(if still_there {
                    self.report.message = Some(format!(
                        "pick not confirmed: object still seen at ({:.1}, {:.1}) cm",
                        s.x_cm, s.y_cm
                    ));
                    Event::PickNotConfirmed
                } else {
                    Event::PickConfirmed
                });
            }
            Err(e) => {
                self.report.message = Some(format!("pick confirmation: {e}"));
                self.pending.push(Event::PickNotConfirmed);
            }
        }
    }

    fn confirm_place(&mut self) {
        let Some(s) = self.chosen.clone() else {
            self.pending.push(Event::PlaceNotConfirmed);
            return;
        };
        match self.look_table() {
            Ok((look, sil)) => {
                let n = self.count_near_place(&look, s.class);
                self.pending.push(if n > self.place_count_before {
                    self.report.message = None;
                    Event::PlaceConfirmed
                } else {
                    let hidden = sil.as_ref().is_some_and(|sil| {
                        sil.covers(self.cfg.place_cm, self.part_radius(&s))
                    });
                    let why = if hidden {
                        " (the arm may hide it)"
                    } else {
                        ""
                    };
                    self.report.message = Some(format!(
                        "place not confirmed: no new object seen within {:.1} cm of the place spot{why}",
                        self.cfg.cycle.place_confirm_cm
                    ));
                    Event::PlaceNotConfirmed
                });
            }
            Err(e) => {
                self.report.message = Some(format!("place confirmation: {e}"));
                self.pending.push(Event::PlaceNotConfirmed);
            }
        }
    }
}
