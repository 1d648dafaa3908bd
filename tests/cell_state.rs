//! Exhaustive transition tests of the cell state machine: every state against
//! every event, plus the paths an operator will see.

use pickcell::cell::state::{
    Action, AfterHome, CellState, Event, Motion, Outcome, SkipReason, in_cycle, step,
};

fn all_outcomes() -> Vec<Outcome> {
    use Outcome::*;
    vec![
        Success,
        NoObject,
        NothingPickable,
        CameraFailed,
        LocalizerFailed,
        PickNotConfirmed,
        PlaceNotConfirmed,
        PathRefused,
        LinkFault,
        DeviceReset,
        Watchdog,
        EStop,
        Fault,
    ]
}

fn all_states() -> Vec<CellState> {
    use CellState::*;
    let mut v = vec![WaitHome, Ready, ConfirmPlace, EStopped];
    for attempt in [1, 2] {
        v.extend([
            Capture { attempt },
            Locate { attempt },
            Choose { attempt },
            Plan { attempt },
            ConfirmPick { attempt },
        ]);
        for motion in [Motion::Pick, Motion::Place, Motion::Home] {
            v.push(Moving { motion, attempt });
        }
        v.push(Homing {
            then: AfterHome::Retry(attempt),
        });
    }
    v.push(Homing {
        then: AfterHome::Park,
    });
    for o in all_outcomes() {
        v.push(Homing {
            then: AfterHome::End(o),
        });
        v.push(Faulted { outcome: o });
    }
    v
}

fn all_events() -> Vec<Event> {
    use Event::*;
    vec![
        HomeConfirmed,
        StartCycle,
        Park,
        FrameCaptured,
        CaptureFailed,
        Located { count: 0 },
        Located { count: 3 },
        LocalizerFailed,
        Chosen,
        NoCandidate,
        Planned,
        Skipped {
            reason: SkipReason::OutOfReach,
        },
        Skipped {
            reason: SkipReason::GraspInfeasible,
        },
        MotionDone,
        MotionRefused,
        PickConfirmed,
        PickNotConfirmed,
        PlaceConfirmed,
        PlaceNotConfirmed,
        LinkFault,
        DeviceReset,
        Watchdog,
        EStop,
        EStopCleared,
    ]
}

fn pose_unknown(s: &CellState) -> bool {
    matches!(
        s,
        CellState::WaitHome | CellState::EStopped | CellState::Faulted { .. }
    )
}

#[test]
fn every_state_answers_every_event_safely() {
    let mut pairs = 0;
    for s in all_states() {
        for e in all_events() {
            pairs += 1;
            let (n, actions) = step(s, e);
            let executes = actions.iter().any(|a| matches!(a, Action::Execute(_)));
            // 1. no motion is ever started from a state where the pose is unknown
            if pose_unknown(&s) {
                assert!(!executes, "{s:?} + {e:?} -> {actions:?}");
            }
            // 2. e-stop always latches, motors off first, pose forgotten
            if e == Event::EStop {
                assert_eq!(n, CellState::EStopped);
                assert_eq!(actions[0], Action::MotorsOff);
                assert!(actions.contains(&Action::SendEStop));
                assert!(actions.contains(&Action::ForgetPose));
            }
            // 3. link fault, reset and watchdog fault the cell, motors off first
            if matches!(e, Event::LinkFault | Event::DeviceReset | Event::Watchdog)
                && s != CellState::EStopped
            {
                assert!(matches!(n, CellState::Faulted { .. }), "{s:?} + {e:?}");
                assert_eq!(actions[0], Action::MotorsOff);
                assert!(actions.contains(&Action::ForgetPose));
            }
            // 4. a faulted or unhomed cell only leaves by a home confirmation,
            //    an e-stop'd one only by the operator clearing it (or staying latched)
            if pose_unknown(&s) && !pose_unknown(&n) {
                assert!(
                    e == Event::HomeConfirmed && !matches!(s, CellState::EStopped),
                    "{s:?} + {e:?} -> {n:?}"
                );
            }
            if s == CellState::EStopped {
                let expect = if e == Event::EStopCleared {
                    CellState::WaitHome
                } else {
                    CellState::EStopped
                };
                assert_eq!(n, expect, "{e:?}");
            }
            // 5. a cycle's outcome is reported exactly when a cycle was running
            //    and is no longer
            let ends = actions
                .iter()
                .filter(|a| matches!(a, Action::EndCycle(_)))
                .count();
            assert!(ends <= 1);
            if ends == 1 {
                assert!(in_cycle(&s) && !in_cycle(&n), "{s:?} + {e:?} -> {n:?}");
            }
            if in_cycle(&s) && !in_cycle(&n) {
                assert_eq!(ends, 1, "{s:?} + {e:?} -> {n:?} must report its outcome");
            }
            // 6. leaving a moving state for a fault always switches motors off
            if matches!(n, CellState::Faulted { .. }) {
                assert_eq!(actions.first(), Some(&Action::MotorsOff), "{s:?} + {e:?}");
            }
        }
    }
    assert!(pairs > 900, "{pairs}");
}

fn run(events: &[Event]) -> (CellState, Vec<Action>) {
    let mut s = CellState::WaitHome;
    let mut all = Vec::new();
    for &e in events {
        let (n, a) = step(s, e);
        s = n;
        all.extend(a);
    }
    (s, all)
}

#[test]
fn happy_path() {
    use Event::*;
    let (s, a) = run(&[
        HomeConfirmed,
        StartCycle,
        FrameCaptured,
        Located { count: 2 },
        Chosen,
        Planned,
        MotionDone,
        PickConfirmed,
        MotionDone,
        PlaceConfirmed,
    ]);
    assert_eq!(s, CellState::Ready);
    assert_eq!(
        a,
        vec![
            Action::SetPoseHome,
            Action::ClearSkips,
            Action::CaptureFrame,
            Action::Locate,
            Action::ChooseObject,
            Action::PlanChosen,
            Action::Execute(Motion::Pick),
            Action::ConfirmPick,
            Action::Execute(Motion::Place),
            Action::ConfirmPlace,
            Action::EndCycle(Outcome::Success),
        ]
    );
}

#[test]
fn nothing_moves_before_home_is_confirmed() {
    use Event::*;
    let (s, a) = run(&[StartCycle]);
    assert!(matches!(
        s,
        CellState::Faulted {
            outcome: Outcome::Fault
        }
    ));
    assert_eq!(a[0], Action::MotorsOff);
    assert!(!a.iter().any(|x| matches!(x, Action::Execute(_))));
}

#[test]
fn unreachable_object_is_left_alone_and_the_next_one_tried() {
    use Event::*;
    let (s, a) = run(&[
        HomeConfirmed,
        StartCycle,
        FrameCaptured,
        Located { count: 2 },
        Chosen,
        Skipped {
            reason: SkipReason::OutOfReach,
        },
        Chosen,
        Skipped {
            reason: SkipReason::GraspInfeasible,
        },
        NoCandidate,
        MotionDone,
    ]);
    assert_eq!(s, CellState::Ready);
    assert!(a.contains(&Action::SkipChosen {
        reason: SkipReason::OutOfReach
    }));
    assert_eq!(a.last(), Some(&Action::EndCycle(Outcome::NothingPickable)));
}

#[test]
fn a_cycle_that_finds_nothing_goes_home_before_it_reports() {
    use Event::*;
    // the last place may have left the arm over the table, at the approach
    // of a part that is gone
    for (events, outcome) in [
        (vec![FrameCaptured, Located { count: 0 }], Outcome::NoObject),
        (vec![CaptureFailed], Outcome::CameraFailed),
        (
            vec![FrameCaptured, LocalizerFailed],
            Outcome::LocalizerFailed,
        ),
        (
            vec![FrameCaptured, Located { count: 1 }, NoCandidate],
            Outcome::NothingPickable,
        ),
    ] {
        let mut all = vec![HomeConfirmed, StartCycle];
        all.extend(events);
        let (s, a) = run(&all);
        assert_eq!(
            s,
            CellState::Homing {
                then: AfterHome::End(outcome)
            }
        );
        assert_eq!(a.last(), Some(&Action::Execute(Motion::Home)));
        assert!(!a.iter().any(|x| matches!(x, Action::EndCycle(_))));
        let (s, a) = step(s, MotionDone);
        assert_eq!((s, a), (CellState::Ready, vec![Action::EndCycle(outcome)]));
    }
}

#[test]
fn the_session_ends_at_home_with_no_cycle_reported() {
    use Event::*;
    let (s, a) = run(&[HomeConfirmed, Park]);
    assert_eq!(
        s,
        CellState::Homing {
            then: AfterHome::Park
        }
    );
    assert_eq!(a.last(), Some(&Action::Execute(Motion::Home)));
    assert_eq!(step(s, MotionDone), (CellState::Ready, vec![]));
    // no way home: motors off, the cell faults, and still no cycle report
    let (n, a) = step(s, MotionRefused);
    assert!(matches!(n, CellState::Faulted { .. }));
    assert_eq!(a, vec![Action::MotorsOff]);
    // nothing parks but a ready cell
    let (n, a) = run(&[Park]);
    assert!(matches!(n, CellState::Faulted { .. }));
    assert!(!a.iter().any(|x| matches!(x, Action::Execute(_))));
}

#[test]
fn pick_not_confirmed_is_retried_once_after_homing() {
    use Event::*;
    let first = [
        HomeConfirmed,
        StartCycle,
        FrameCaptured,
        Located { count: 1 },
        Chosen,
        Planned,
        MotionDone,
        PickNotConfirmed,
    ];
    let (s, a) = run(&first);
    assert_eq!(
        s,
        CellState::Homing {
            then: AfterHome::Retry(2)
        }
    );
    assert_eq!(a.last(), Some(&Action::Execute(Motion::Home)));
    let mut second = first.to_vec();
    second.extend([
        MotionDone,
        FrameCaptured,
        Located { count: 1 },
        Chosen,
        Planned,
        MotionDone,
        PickNotConfirmed,
    ]);
    let (s, _) = run(&second);
    assert_eq!(
        s,
        CellState::Homing {
            then: AfterHome::End(Outcome::PickNotConfirmed)
        }
    );
    second.push(MotionDone);
    let (s, a) = run(&second);
    assert_eq!(s, CellState::Ready);
    assert_eq!(a.last(), Some(&Action::EndCycle(Outcome::PickNotConfirmed)));
}

#[test]
fn place_not_confirmed_ends_the_cycle() {
    use Event::*;
    let (s, a) = run(&[
        HomeConfirmed,
        StartCycle,
        FrameCaptured,
        Located { count: 1 },
        Chosen,
        Planned,
        MotionDone,
        PickConfirmed,
        MotionDone,
        PlaceNotConfirmed,
    ]);
    assert_eq!(s, CellState::Ready);
    assert_eq!(
        a.last(),
        Some(&Action::EndCycle(Outcome::PlaceNotConfirmed))
    );
}

#[test]
fn device_reset_mid_move_needs_home_again() {
    use Event::*;
    let (s, a) = run(&[
        HomeConfirmed,
        StartCycle,
        FrameCaptured,
        Located { count: 1 },
        Chosen,
        Planned,
        DeviceReset,
    ]);
    assert_eq!(
        s,
        CellState::Faulted {
            outcome: Outcome::DeviceReset
        }
    );
    assert_eq!(a.last(), Some(&Action::EndCycle(Outcome::DeviceReset)));
    // starting again without re-homing is refused (stays faulted, no motion)
    let (n, acts) = step(s, StartCycle);
    assert!(matches!(n, CellState::Faulted { .. }));
    assert!(!acts.iter().any(|x| matches!(x, Action::Execute(_))));
    let (n, _) = step(s, HomeConfirmed);
    assert_eq!(n, CellState::Ready);
}

#[test]
fn estop_needs_clear_then_home() {
    use Event::*;
    let (s, _) = run(&[HomeConfirmed, StartCycle, EStop]);
    assert_eq!(s, CellState::EStopped);
    let (n, _) = step(s, HomeConfirmed);
    assert_eq!(
        n,
        CellState::EStopped,
        "home confirmation alone does not clear an e-stop"
    );
    let (n, _) = step(s, EStopCleared);
    assert_eq!(n, CellState::WaitHome);
    let (n, _) = step(n, HomeConfirmed);
    assert_eq!(n, CellState::Ready);
}

#[test]
fn a_path_refused_mid_pick_homes_with_the_pose_kept_and_ends_path_refused() {
    use Event::*;
    for motion_done in [0, 1] {
        // refused in the pick's motion, or (after the pick was confirmed)
        // in the place's
        let mut events = vec![
            HomeConfirmed,
            StartCycle,
            FrameCaptured,
            Located { count: 1 },
            Chosen,
            Planned,
        ];
        if motion_done == 1 {
            events.extend([MotionDone, PickConfirmed]);
        }
        events.push(MotionRefused);
        let (s, a) = run(&events);
        assert_eq!(
            s,
            CellState::Homing {
                then: AfterHome::End(Outcome::PathRefused)
            }
        );
        // nothing ran, so the pose is still known: home, no fault
        assert!(!a.contains(&Action::ForgetPose), "{a:?}");
        assert_eq!(a.last(), Some(&Action::Execute(Motion::Home)));
        events.push(MotionDone);
        let (s, a) = run(&events);
        assert_eq!(s, CellState::Ready);
        assert_eq!(a.last(), Some(&Action::EndCycle(Outcome::PathRefused)));
    }
}

/// Regression (issue 16 item 7, `fault` in cycle 19 of the unattended run):
/// a refused path home ends the cycle `path_refused`, not `fault`, and the
/// pose stays known.
#[test]
fn a_refused_path_home_ends_path_refused_not_fault() {
    use Event::*;
    let mut events = vec![
        HomeConfirmed,
        StartCycle,
        FrameCaptured,
        Located { count: 1 },
        Chosen,
        Planned,
        MotionDone,
        PickNotConfirmed,
        MotionDone,
        FrameCaptured,
        Located { count: 1 },
        Chosen,
        Planned,
        MotionDone,
        PickNotConfirmed,
    ];
    events.push(MotionRefused);
    let (s, a) = run(&events);
    assert_eq!(
        s,
        CellState::Faulted {
            outcome: Outcome::PathRefused
        }
    );
    assert!(a.contains(&Action::MotorsOff), "{a:?}");
    assert!(!a.contains(&Action::ForgetPose), "{a:?}");
    assert_eq!(a.last(), Some(&Action::EndCycle(Outcome::PathRefused)));
}
