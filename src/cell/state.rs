//! The cell's state machine: a pure transition function
//! `step(state, event) -> (state, actions)` that decides every step of a pick
//! cycle and the answer to every failure. The executor (`cell::cycle`)
//! carries out the actions and feeds back what happened as events; nothing
//! here does I/O or reads a clock, so every transition is tested with plain
//! values.
//!
//! Safety rules the machine enforces:
//! - it starts in [`CellState::WaitHome`]: nothing moves until the operator
//!   confirms the arm stands at its home pose;
//! - every failure while the arm may be moving produces [`Action::MotorsOff`]
//!   before anything else;
//! - after a link fault, device reset, watchdog or e-stop the arm's pose is no
//!   longer known, and only a new home confirmation lets it move again;
//! - an event that makes no sense in a state is treated as a fault.

use serde::Serialize;

/// Which motion of a cycle the arm is executing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Motion {
    /// approach, descend, close, lift, and carry to above the place spot
    /// (so the pick spot is in clear view for the confirmation)
    Pick,
    /// descend at the place spot, open, lift, and go on to the approach over
    /// the part the next cycle will take, or home when there is none (the
    /// place spot in clear view for the confirmation either way)
    Place,
    /// back to the home pose
    Home,
}

/// What follows when a homing motion ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum AfterHome {
    /// report the cycle's outcome
    End(Outcome),
    /// look again and pick again (attempt number)
    Retry(u8),
    /// the session ends with the arm at home: no cycle to report
    Park,
}

/// Where a cycle ended, for the report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Success,
    NoObject,
    NothingPickable,
    CameraFailed,
    LocalizerFailed,
    PickNotConfirmed,
    PlaceNotConfirmed,
    /// a move of the pick or place was refused before any of its commands
    /// ran (no safe path from where the arm is, after a marker correction)
    PathRefused,
    LinkFault,
    DeviceReset,
    Watchdog,
    EStop,
    Fault,
}

impl Outcome {
    pub fn as_str(&self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::NoObject => "no_object",
            Outcome::NothingPickable => "nothing_pickable",
            Outcome::CameraFailed => "camera_failed",
            Outcome::LocalizerFailed => "localizer_failed",
            Outcome::PickNotConfirmed => "pick_not_confirmed",
            Outcome::PlaceNotConfirmed => "place_not_confirmed",
            Outcome::PathRefused => "path_refused",
            Outcome::LinkFault => "link_fault",
            Outcome::DeviceReset => "device_reset",
            Outcome::Watchdog => "watchdog",
            Outcome::EStop => "estop",
            Outcome::Fault => "fault",
        }
    }
}

/// Why an object was left alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum SkipReason {
    OutOfReach,
    GraspInfeasible,
}

/// States of the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum CellState {
    /// the arm's pose is not established: nothing moves
    WaitHome,
    /// pose known, arm at home, waiting for a cycle
    Ready,
    /// taking a frame (attempt 1 or 2 of this cycle's pick)
    Capture { attempt: u8 },
    /// running the localizer on the frame
    Locate { attempt: u8 },
    /// choosing the next candidate object
    Choose { attempt: u8 },
    /// planning grasp, IK and motor commands for the chosen object
    Plan { attempt: u8 },
    /// executing a motion
    Moving { motion: Motion, attempt: u8 },
    /// checking by vision that the object left its spot (arm above the place spot)
    ConfirmPick { attempt: u8 },
    /// checking by vision that the object is at the place spot (arm at home)
    ConfirmPlace,
    /// homing; what follows is decided when home is reached
    Homing { then: AfterHome },
    /// e-stop latched: motors off, the operator must reset and re-home
    EStopped,
    /// a fault (link, reset, watchdog, unexpected event): pose unknown
    Faulted { outcome: Outcome },
}

/// What happened, as reported by the executor (or the operator).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Event {
    /// the operator confirms the arm stands at home (or a guided procedure did)
    HomeConfirmed,
    /// start one pick cycle
    StartCycle,
    /// the session is over: take the arm home
    Park,
    FrameCaptured,
    CaptureFailed,
    /// the localizer found this many detections in the workspace
    Located {
        count: usize,
    },
    LocalizerFailed,
    /// an object was chosen
    Chosen,
    /// every candidate has been tried and left alone
    NoCandidate,
    Planned,
    /// the chosen object cannot be picked: left alone, next object
    Skipped {
        reason: SkipReason,
    },
    /// the motion's last DONE arrived with reason OK
    MotionDone,
    /// a motion could not be planned or was refused before any command was sent
    MotionRefused,
    PickConfirmed,
    PickNotConfirmed,
    PlaceConfirmed,
    PlaceNotConfirmed,
    /// retries exhausted, port gone, or a timeout
    LinkFault,
    /// `BOOT` seen mid-session: the device reset, motors off, pose unknown
    DeviceReset,
    /// the device's watchdog stopped a move
    Watchdog,
    /// emergency stop (operator Ctrl-C, `! ESTOP` from the device)
    EStop,
    /// the operator cleared the e-stop (the device got `RESET`)
    EStopCleared,
}

/// What the executor must do next, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Action {
    /// switch every motor off now (STOP, or the e-stop byte when the link is in doubt)
    MotorsOff,
    /// send the e-stop byte 0x18
    SendEStop,
    /// forget the dead-reckoned pose
    ForgetPose,
    /// take the dead-reckoned pose to be the home pose
    SetPoseHome,
    CaptureFrame,
    Locate,
    /// choose the next object not yet left alone this cycle
    ChooseObject,
    /// mark the chosen object as left alone for the rest of the cycle
    SkipChosen {
        reason: SkipReason,
    },
    /// forget the objects left alone (a new frame was taken)
    ClearSkips,
    PlanChosen,
    Execute(Motion),
    ConfirmPick,
    ConfirmPlace,
    /// the cycle is over with this outcome
    EndCycle(Outcome),
}

/// Number of pick attempts per cycle (the first try and one retry).
pub const PICK_ATTEMPTS: u8 = 2;

/// True in states where a motor may be running.
pub fn may_move(s: &CellState) -> bool {
    matches!(s, CellState::Moving { .. } | CellState::Homing { .. })
}

/// The transition function.
pub fn step(state: CellState, event: Event) -> (CellState, Vec<Action>) {
    use Action as A;
    use CellState as S;
    use Event as E;

    // A latched e-stop stays latched whatever happens, until the operator clears it.
    if state == S::EStopped {
        return match event {
            E::EStopCleared => (S::WaitHome, vec![]),
            // pressing it again sends it again
            E::EStop => (S::EStopped, vec![A::MotorsOff, A::SendEStop, A::ForgetPose]),
            _ => (S::EStopped, vec![]),
        };
    }
    // Failures that apply in every other state come first.
    match event {
        E::EStop => {
            let mut a = vec![A::MotorsOff, A::SendEStop, A::ForgetPose];
            if in_cycle(&state) {
                a.push(A::EndCycle(Outcome::EStop));
            }
            return (S::EStopped, a);
        }
        E::DeviceReset => {
            let mut a = vec![A::MotorsOff, A::ForgetPose];
            if in_cycle(&state) {
                a.push(A::EndCycle(Outcome::DeviceReset));
            }
            return (
                S::Faulted {
                    outcome: Outcome::DeviceReset,
                },
                a,
            );
        }
        E::LinkFault | E::Watchdog => {
            let outcome = if event == E::LinkFault {
                Outcome::LinkFault
            } else {
                Outcome::Watchdog
            };
            let mut a = vec![A::MotorsOff, A::ForgetPose];
            if in_cycle(&state) {
                a.push(A::EndCycle(outcome));
            }
            return (S::Faulted { outcome }, a);
        }
        _ => {}
    }

    match (state, event) {
        // Establishing the pose.
        (S::WaitHome | S::Faulted { .. }, E::HomeConfirmed) => (S::Ready, vec![A::SetPoseHome]),
        (S::Ready, E::HomeConfirmed) => (S::Ready, vec![A::SetPoseHome]),
        (S::Ready, E::Park) => home_then(AfterHome::Park),
        (
            S::Homing {
                then: AfterHome::Park,
            },
            E::MotionDone,
        ) => (S::Ready, vec![]),

        // A cycle.
        (S::Ready, E::StartCycle) => (
            S::Capture { attempt: 1 },
            vec![A::ClearSkips, A::CaptureFrame],
        ),
        (S::Capture { attempt }, E::FrameCaptured) => (S::Locate { attempt }, vec![A::Locate]),
        (S::Capture { .. }, E::CaptureFailed) => end_at_home(Outcome::CameraFailed),
        (S::Locate { .. }, E::Located { count: 0 }) => end_at_home(Outcome::NoObject),
        (S::Locate { attempt }, E::Located { .. }) => {
            (S::Choose { attempt }, vec![A::ChooseObject])
        }
        (S::Locate { .. }, E::LocalizerFailed) => end_at_home(Outcome::LocalizerFailed),
        (S::Choose { attempt }, E::Chosen) => (S::Plan { attempt }, vec![A::PlanChosen]),
        (S::Choose { .. }, E::NoCandidate) => end_at_home(Outcome::NothingPickable),
        (S::Plan { attempt }, E::Planned) => (
            S::Moving {
                motion: Motion::Pick,
                attempt,
            },
            vec![A::Execute(Motion::Pick)],
        ),
        (S::Plan { attempt }, E::Skipped { reason }) => (
            S::Choose { attempt },
            vec![A::SkipChosen { reason }, A::ChooseObject],
        ),
        (
            S::Moving {
                motion: Motion::Pick,
                attempt,
            },
            E::MotionDone,
        ) => (S::ConfirmPick { attempt }, vec![A::ConfirmPick]),
        (S::ConfirmPick { .. }, E::PickConfirmed) => (
            S::Moving {
                motion: Motion::Place,
                attempt: 0,
            },
            vec![A::Execute(Motion::Place)],
        ),
        (S::ConfirmPick { attempt }, E::PickNotConfirmed) => {
            if attempt < PICK_ATTEMPTS {
                // one retry: home, look again, pick again
                home_then(AfterHome::Retry(attempt + 1))
            } else {
                home_then(AfterHome::End(Outcome::PickNotConfirmed))
            }
        }
        (
            S::Moving {
                motion: Motion::Place,
                ..
            },
            E::MotionDone,
        ) => (S::ConfirmPlace, vec![A::ConfirmPlace]),
        (S::ConfirmPlace, E::PlaceConfirmed) => (S::Ready, vec![A::EndCycle(Outcome::Success)]),
        (S::ConfirmPlace, E::PlaceNotConfirmed) => {
            (S::Ready, vec![A::EndCycle(Outcome::PlaceNotConfirmed)])
        }
        (
            S::Homing {
                then: AfterHome::End(outcome),
            },
            E::MotionDone,
        ) => (S::Ready, vec![A::EndCycle(outcome)]),
        (
            S::Homing {
                then: AfterHome::Retry(attempt),
            },
            E::MotionDone,
        ) => (S::Capture { attempt }, vec![A::ClearSkips, A::CaptureFrame]),
        // A move refused before its commands were sent (no safe path or plan
        // from where the arm is now, e.g. after a marker correction): what
        // ran before it is dead-reckoned, so the pose is still known; go
        // home and end the cycle (the executor marks the part failed).
        (S::Moving { .. }, E::MotionRefused) => home_then(AfterHome::End(Outcome::PathRefused)),
        // No clear path home either (even raising the shoulder first): the
        // pose is still known, nothing moved, but the arm cannot get home by
        // itself; the cycle ends `path_refused` (not a fault of the cell),
        // motors off, and an operator must bring the arm home.
        (S::Homing { .. }, E::MotionRefused) => {
            let mut a = vec![A::MotorsOff];
            if in_cycle(&state) {
                a.push(A::EndCycle(Outcome::PathRefused));
            }
            (
                S::Faulted {
                    outcome: Outcome::PathRefused,
                },
                a,
            )
        }
        // The camera failed while the pick looked at the gripper marker: the
        // pose is still dead reckoned, so home open loop and end the cycle
        // (it cannot be confirmed without a picture).
        (
            S::Moving {
                motion: Motion::Pick,
                ..
            },
            E::CaptureFailed,
        ) => home_then(AfterHome::End(Outcome::CameraFailed)),

        // Anything else is unexpected: stop the motors and fault.
        (s, _) => {
            let mut a = vec![A::MotorsOff, A::ForgetPose];
            if in_cycle(&s) {
                a.push(A::EndCycle(Outcome::Fault));
            }
            (
                S::Faulted {
                    outcome: Outcome::Fault,
                },
                a,
            )
        }
    }
}

/// True while a cycle is running (its outcome has not been reported). The
/// trip home at a session's end is no cycle.
pub fn in_cycle(s: &CellState) -> bool {
    !matches!(
        s,
        CellState::WaitHome
            | CellState::Ready
            | CellState::EStopped
            | CellState::Faulted { .. }
            | CellState::Homing {
                then: AfterHome::Park
            }
    )
}

fn home_then(then: AfterHome) -> (CellState, Vec<Action>) {
    (
        CellState::Homing { then },
        vec![Action::Execute(Motion::Home)],
    )
}

/// A cycle that ends before any motion of its own: home first (the arm may
/// stand over the table, where the last place left it for this cycle's
/// part), then the report. Nothing moves when it is at home already.
fn end_at_home(outcome: Outcome) -> (CellState, Vec<Action>) {
    home_then(AfterHome::End(outcome))
}
