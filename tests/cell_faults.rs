//! Whole pick cycles in process, on a virtual clock, over the fault-injecting
//! link (issue 7, section 7): the executor (`Cycle::run_cycle`) with the real
//! `LinkDriver` over `ArmLink<FaultyTransport<SimPort<VirtualClock>>>` to a
//! `SimDevice` driving the arm twin. No test sleeps: every wait of the link
//! and every motor millisecond of the device is virtual time.
//!
//! The eyes are a fake that reports the twin's TRUE objects (read from the
//! shared `SimCell` world): these tests are about the link and the state
//! machine, not about vision, so a perfect localizer keeps vision errors out
//! of the outcomes. The controller still only learns what a real one would:
//! where objects lie, never the arm's true pose.
//!
//! Between the host's `ArmLink` and the `FaultyTransport` sits a [`Tap`]: it
//! records every byte the host wrote (before any damage), so the MOVEs the
//! driver sent can be compared with the MOVEs the device executed, and it
//! injects the scripted faults of a test (cable cut, port gone, device reset,
//! e-stop on the device, host paused) at a chosen moment of a chosen move.

#![cfg(feature = "sim")]

mod common;

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::{Arc, Mutex};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use pickcell::arm::motion::MotorCommand;
use pickcell::cell::cycle::Sighting;
use pickcell::cell::cycle::{ArmDriver, Cycle, CycleReport, DriveError, Eyes, EyesError, Look};
use pickcell::cell::drive::{LinkDriver, SharedLink};
use pickcell::cell::gate::GateToken;
use pickcell::cell::state::{CellState, Outcome};
use pickcell::config::CellConfig;
use pickcell::link::client::{ArmLink, LinkOptions};
use pickcell::link::clock::{Clock, VirtualClock};
use pickcell::link::protocol::{self, DeviceState, LineReader, Request, RxItem};
use pickcell::link::transport::{FaultConfig, FaultyTransport};
use pickcell::sim::arm::SimCell;
use pickcell::sim::device::{SimDevice, SimPort};
use pickcell::sim::world::{ScatterOptions, World};

/// The port name the link reports in its errors.
const PORT: &str = "faulty-sim";

/// The twin's operator lays parts within this angle of radial (as the dry
/// run's operator does): the arm has no wrist roll.
const RADIAL_SPREAD_DEG: f64 = 15.0;

fn cfg() -> CellConfig {
    CellConfig::default_cell().expect("default config")
}

fn lock_cell(c: &Arc<Mutex<SimCell>>) -> std::sync::MutexGuard<'_, SimCell> {
    c.lock().unwrap_or_else(|p| p.into_inner())
}

fn lock_dev(d: &Arc<Mutex<SimDevice>>) -> std::sync::MutexGuard<'_, SimDevice> {
    d.lock().unwrap_or_else(|p| p.into_inner())
}

// ------------------------------------------------------------------ eyes

/// Perfect eyes: the twin's objects lying on the table, as sightings. A
/// look takes 40 ms of virtual time (no move runs during a look).
struct TrueEyes {
    cell: Arc<Mutex<SimCell>>,
    clock: VirtualClock,
    looks: usize,
    /// the device resets during this look (counted from 1), while no move runs
    reboot_at_look: Option<(usize, Arc<Mutex<SimDevice>>)>,
}

impl Eyes for TrueEyes {
    fn look(&mut self) -> Result<Look, EyesError> {
        self.clock.advance(40);
        self.looks += 1;
        if let Some((n, dev)) = &self.reboot_at_look
            && *n == self.looks
        {
            lock_dev(dev).reboot(self.clock.now_ms());
        }
        let c = lock_cell(&self.cell);
        let sightings = c
            .world
            .objects
            .iter()
            .filter(|o| !o.held)
            .map(|o| Sighting {
                class: o.class,
                x_cm: o.x_cm,
                y_cm: o.y_cm,
                angle_rad: o.angle_rad,
                center_px: [0.0, 0.0],
                score: 1.0,
            })
            .collect();
        Ok(Look {
            sightings,
            capture_ms: 40.0,
            ..Look::default()
        })
    }
}

// ------------------------------------------------------------------- tap

/// A fault a test injects at a chosen moment.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Inject {
    /// the cable is cut but the port stays: bytes go nowhere either way
    Stall,
    /// the port is gone (USB unplugged): reads and writes fail
    Unplug,
    /// the microcontroller resets (`SimDevice::reboot`)
    Reboot,
    /// the e-stop on the device side is hit (its 0x18 input)
    DeviceEStop,
    /// the host is paused for this many ms (it sends nothing meanwhile)
    HostPause(u64),
}

/// What the tap saw and what it is told to do; shared with the test.
#[derive(Default)]
struct TapLog {
    /// every MOVE line the host wrote: (seq, command, retransmission?)
    moves: Vec<(u8, [i32; 5], bool)>,
    /// e-stop bytes the host wrote
    estops: usize,
    /// the previous complete line the host wrote (a retransmission repeats it)
    last_line: Option<Vec<u8>>,
    /// the fault to inject, and the virtual time at which to inject it
    plan: Option<(Inject, u64)>,
    /// when the fault was injected, and how many MOVE lines had been written then
    injected: Option<(u64, usize)>,
    /// the cut in force
    cut: Option<Inject>,
}

/// Host side of the fault-injecting transport: records, then injects.
struct Tap<T> {
    inner: T,
    reader: LineReader,
    log: Rc<RefCell<TapLog>>,
    dev: Arc<Mutex<SimDevice>>,
    clock: VirtualClock,
}

impl<T> Tap<T> {
    /// Inject the planned fault when its time has come.
    fn tick(&mut self) {
        let now = self.clock.now_ms();
        let due = {
            let mut l = self.log.borrow_mut();
            match l.plan {
                Some((f, at)) if now >= at => {
                    l.plan = None;
                    let n = l.moves.len();
                    l.injected = Some((now, n));
                    Some(f)
                }
                _ => None,
            }
        };
        match due {
            Some(f @ (Inject::Stall | Inject::Unplug)) => self.log.borrow_mut().cut = Some(f),
            Some(Inject::Reboot) => lock_dev(&self.dev).reboot(now),
            Some(Inject::DeviceEStop) => lock_dev(&self.dev).receive(&[protocol::ESTOP_BYTE], now),
            Some(Inject::HostPause(ms)) => self.clock.advance(ms),
            None => {}
        }
    }

    fn unplugged() -> std::io::Error {
        std::io::Error::new(std::io::ErrorKind::BrokenPipe, "port gone (test)")
    }
}

impl<T: std::io::Read> std::io::Read for Tap<T> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.tick();
        match self.log.borrow().cut {
            Some(Inject::Unplug) => return Err(Self::unplugged()),
            Some(_) => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::WouldBlock,
                    "no data",
                ));
            }
            None => {}
        }
        self.inner.read(buf)
    }
}

impl<T: std::io::Write> std::io::Write for Tap<T> {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.tick();
        {
            let mut l = self.log.borrow_mut();
            for item in self.reader.push_all(data) {
                match item {
                    RxItem::Estop => l.estops += 1,
                    RxItem::Line(line) => {
                        let again = l.last_line.as_deref() == Some(&line[..]);
                        if let Ok((seq, Request::Move(cmd))) =
                            protocol::decode_request(&line, 10_000)
                        {
                            l.moves.push((seq, cmd, again));
                        }
                        l.last_line = Some(line);
                    }
                    RxItem::TooLong => l.last_line = None,
                }
            }
            match l.cut {
                Some(Inject::Unplug) => return Err(Self::unplugged()),
                Some(_) => return Ok(data.len()), // into the cut cable
                None => {}
            }
        }
        self.inner.write(data)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

// ---------------------------------------------------------------- driver

/// What the driver was asked to do and what came of it.
/// What a logged move did: what ran, or the kind and message of its error.
type Ran = Result<MotorCommand, (Kind, String)>;

/// Which [`DriveError`] a logged move ended in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    LinkFault,
    DeviceReset,
    Watchdog,
    EStop,
    Refused,
    Stopped,
}

impl Kind {
    fn of(e: &DriveError) -> Kind {
        match e {
            DriveError::LinkFault(_) => Kind::LinkFault,
            DriveError::DeviceReset { .. } => Kind::DeviceReset,
            DriveError::Watchdog { .. } => Kind::Watchdog,
            DriveError::EStop { .. } => Kind::EStop,
            DriveError::Refused(_) => Kind::Refused,
            DriveError::Stopped => Kind::Stopped,
        }
    }
}

#[derive(Default)]
struct DriveLog {
    /// each run_move: the command and whether it ran to its end (what ran,
    /// or the error's kind and message)
    moves: Vec<(MotorCommand, Ran)>,
    motors_off: usize,
    estops: usize,
}

/// When to inject: at the `nth` move (counted from 0 over the whole test)
/// whose longest motor runs at least `min_ms`, `after_ms` after it starts.
#[derive(Clone, Copy)]
struct Trigger {
    inject: Inject,
    min_ms: i32,
    nth: usize,
    after_ms: u64,
}

type Link = ArmLink<Tap<FaultyTransport<SimPort<VirtualClock>>>, VirtualClock>;

/// The real `LinkDriver`, wrapped to log what it is asked and to arm the
/// tap's fault when the chosen move starts.
struct Watched {
    inner: LinkDriver<Tap<FaultyTransport<SimPort<VirtualClock>>>, VirtualClock>,
    log: Rc<RefCell<DriveLog>>,
    tap: Rc<RefCell<TapLog>>,
    clock: VirtualClock,
    trigger: Option<Trigger>,
    long_moves: usize,
}

impl ArmDriver for Watched {
    fn run_move(
        &mut self,
        cmd: &MotorCommand,
        pass: GateToken,
    ) -> Result<MotorCommand, DriveError> {
        if let Some(t) = self.trigger {
            let longest = cmd.iter().map(|m| m.abs()).max().unwrap_or(0);
            if longest >= t.min_ms {
                if self.long_moves == t.nth {
                    self.tap.borrow_mut().plan = Some((t.inject, self.clock.now_ms() + t.after_ms));
                    self.trigger = None;
                }
                self.long_moves += 1;
            }
        }
        let r = self.inner.run_move(cmd, pass);
        let logged = r
            .as_ref()
            .map(|ran| *ran)
            .map_err(|e| (Kind::of(e), e.to_string()));
        self.log.borrow_mut().moves.push((*cmd, logged));
        r
    }
    fn motors_off(&mut self) -> Result<(), DriveError> {
        self.log.borrow_mut().motors_off += 1;
        self.inner.motors_off()
    }
    fn estop(&mut self) -> Result<(), DriveError> {
        self.log.borrow_mut().estops += 1;
        self.inner.estop()
    }
}

// ------------------------------------------------------------------- rig

/// The whole cell in one thread: twin, device, faulty link, executor.
struct Rig {
    cfg: CellConfig,
    clock: VirtualClock,
    dev: Arc<Mutex<SimDevice>>,
    cell: Arc<Mutex<SimCell>>,
    cycle: Cycle<TrueEyes, Watched, VirtualClock>,
    /// the operator's own handle on the link (the cycle's driver is its own)
    link: SharedLink<Tap<FaultyTransport<SimPort<VirtualClock>>>, VirtualClock>,
    tap: Rc<RefCell<TapLog>>,
    drive: Rc<RefCell<DriveLog>>,
    rng: ChaCha8Rng,
}

impl Rig {
    fn new(seed: u64, faults: FaultConfig, opts: LinkOptions, trigger: Option<Trigger>) -> Rig {
        let cfg = cfg();
        let clock = VirtualClock::new();
        let (cell, dev) = common::twin(&cfg, &clock, seed, 1.0);
        let tap = Rc::new(RefCell::new(TapLog::default()));
        let port = Tap {
            inner: FaultyTransport::new(
                SimPort::new(dev.clone(), clock.clone()),
                faults,
                Arc::new(clock.clone()),
            ),
            reader: LineReader::device(),
            log: tap.clone(),
            dev: dev.clone(),
            clock: clock.clone(),
        };
        let mut link: Link = ArmLink::new(port, clock.clone(), PORT, opts);
        // a damaged HELLO is retried, as an operator would
        let mut tries = 0;
        while let Err(e) = link.hello() {
            tries += 1;
            assert!(tries < 5, "no session after {tries} HELLOs: {e}");
        }
        let drive = Rc::new(RefCell::new(DriveLog::default()));
        let inner = LinkDriver::new(link);
        let link = inner.link.clone();
        let driver = Watched {
            inner,
            log: drive.clone(),
            tap: tap.clone(),
            clock: clock.clone(),
            trigger,
            long_moves: 0,
        };
        let eyes = TrueEyes {
            cell: cell.clone(),
            clock: clock.clone(),
            looks: 0,
            reboot_at_look: None,
        };
        let cycle = Cycle::new(&cfg, eyes, driver, clock.clone());
        let mut rig = Rig {
            cfg,
            clock,
            dev,
            cell,
            cycle,
            link,
            tap,
            drive,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xFA17),
        };
        rig.scatter();
        // the twin starts at home; the operator confirms it
        rig.cycle.confirm_home();
        rig
    }

    fn scatter(&mut self) {
        let opts = ScatterOptions {
            count: 4,
            radial_spread_rad: Some(RADIAL_SPREAD_DEG.to_radians()),
            ..ScatterOptions::default()
        };
        let w = World::scatter(&self.cfg, &opts, &mut self.rng);
        lock_cell(&self.cell).world = w;
    }

    /// The operator between cycles: empties the bin at the place spot,
    /// refills the table when it is empty or the cell found nothing it could
    /// pick (as the dry run's operator does), puts the arm at home and
    /// confirms it.
    fn tidy(&mut self, last: Outcome) {
        let [px, py] = self.cfg.place_cm;
        let zone = self.cfg.cycle.place_zone_cm;
        let left = {
            let mut c = lock_cell(&self.cell);
            c.world
                .objects
                .retain(|o| o.held || (o.x_cm - px).hypot(o.y_cm - py) > zone);
            c.world.objects.len()
        };
        if left == 0 || matches!(last, Outcome::NothingPickable | Outcome::NoObject) {
            self.scatter();
        }
        lock_cell(&self.cell).arm.set_joints(self.cfg.home);
        self.cycle.confirm_home();
    }

    /// After a fault: the operator waits for the arm to stand still, clears
    /// the device and greets it again, puts the arm at home and confirms.
    fn recover(&mut self, last: Outcome) {
        self.clock.advance(2_000);
        let mut link = self.link.borrow_mut();
        for _ in 0..5 {
            if link.hello().is_ok() && link.reset().is_ok() {
                break;
            }
        }
        drop(link);
        if self.cycle.state() == CellState::EStopped {
            self.cycle.estop_cleared();
        }
        self.tidy(last);
    }

    fn link_stats(&self) -> pickcell::link::client::LinkStats {
        self.link.borrow().stats()
    }

    fn fault_stats(&self) -> pickcell::link::transport::FaultStats {
        self.link.borrow().transport().inner.stats()
    }

    /// The MOVEs the host sent, retransmissions left out, as seqs.
    fn sent_seqs(&self) -> Vec<u8> {
        self.tap
            .borrow()
            .moves
            .iter()
            .filter(|m| !m.2)
            .map(|m| m.0)
            .collect()
    }

    /// Let virtual time pass with nobody talking, and the device see it.
    fn idle(&self, ms: u64) {
        self.clock.advance(ms);
        lock_dev(&self.dev).poll(self.clock.now_ms());
    }

    /// The twin's true joints.
    fn joints(&self) -> [f64; 5] {
        lock_cell(&self.cell).true_joints().to_array()
    }
}

/// How many of the MOVEs `sent` the device did not execute, checking that
/// it executed no other (none twice, none unsent), in the order sent.
fn unexecuted(executed: &[u8], sent: &[u8]) -> usize {
    let mut e = executed.iter().peekable();
    let mut missing = 0;
    for s in sent {
        if e.peek() == Some(&s) {
            e.next();
        } else {
            missing += 1;
        }
    }
    assert!(e.next().is_none(), "the device ran a MOVE nobody sent");
    missing
}

/// Outcomes of a cycle that ran without a fault of the link or the device.
fn non_fault(o: Outcome) -> bool {
    matches!(
        o,
        Outcome::Success
            | Outcome::NoObject
            | Outcome::NothingPickable
            | Outcome::PickNotConfirmed
            | Outcome::PlaceNotConfirmed
    )
}

fn describe(r: &CycleReport) -> String {
    format!(
        "{} ({} moves): {:?}",
        r.outcome.as_str(),
        r.moves,
        r.message
    )
}

// ----------------------------------------------------------------- tests

/// What a run of cycles did.
struct Run {
    outcomes: Vec<Outcome>,
    /// cycles ended by a link fault (retries exhausted)
    exhausted: usize,
    /// every command the driver was asked to run, in order
    commands: Vec<MotorCommand>,
    /// the twin's true joints at the end
    joints: [f64; 5],
}

/// `cycles` cycles with the operator tidying (or recovering) in between.
/// Checks, for each cycle, that it ended in a non-fault outcome with the
/// cell ready, or in a link fault because the retries ran out, with the cell
/// faulted, the pose forgotten and nothing run after the failing move.
/// The same outcomes, the same commands and the same final true pose.
fn assert_same_run(run: &Run, base: &Run) {
    assert_eq!(run.outcomes, base.outcomes);
    assert_eq!(run.commands, base.commands);
    for (a, b) in run.joints.iter().zip(&base.joints) {
        assert!(
            (a - b).abs() < 1e-9,
            "{:?} vs {:?}",
            run.joints,
            base.joints
        );
    }
}

fn run_cycles(rig: &mut Rig, cycles: usize, label: &str) -> Run {
    let mut outcomes = Vec::new();
    let mut exhausted = 0;
    for k in 0..cycles {
        if let Some(&last) = outcomes.last() {
            if rig.cycle.state() == CellState::Ready {
                rig.tidy(last);
            } else {
                rig.recover(last);
            }
        }
        let moves_before = rig.drive.borrow().moves.len();
        let r = rig.cycle.run_cycle();
        outcomes.push(r.outcome);
        let drive = rig.drive.borrow();
        assert_eq!(drive.moves.len() - moves_before, r.moves, "cycle {k}");
        if non_fault(r.outcome) {
            assert_eq!(rig.cycle.state(), CellState::Ready, "cycle {k}");
            assert!(drive.moves[moves_before..].iter().all(|(_, r)| r.is_ok()));
            continue;
        }
        // a fault on a noisy link is only the retries running out
        assert_eq!(r.outcome, Outcome::LinkFault, "cycle {k}: {}", describe(&r));
        let msg = r.message.clone().unwrap_or_default();
        eprintln!("{label}, cycle {k}: {msg}");
        assert!(
            msg.contains("retransmissions") && msg.contains(PORT),
            "cycle {k}: {msg}"
        );
        assert_eq!(
            rig.cycle.state(),
            CellState::Faulted {
                outcome: Outcome::LinkFault
            }
        );
        assert!(rig.cycle.pose().is_none());
        // the failing move was the cycle's last
        let (_, last) = drive.moves.last().expect("a move failed");
        assert!(last.is_err(), "cycle {k}");
        assert!(
            drive.moves[moves_before..drive.moves.len() - 1]
                .iter()
                .all(|(_, r)| r.is_ok())
        );
        drop(drive);
        // the motors are off: the host's STOP got through, or the device's
        // watchdog stopped them
        rig.idle(1_000);
        let st = lock_dev(&rig.dev).state();
        eprintln!("{label}, cycle {k}: device {st:?} after the fault");
        assert_ne!(st, DeviceState::Moving, "cycle {k}");
        exhausted += 1;
    }
    let commands: Vec<MotorCommand> = rig.drive.borrow().moves.iter().map(|m| m.0).collect();
    // the figures of the run
    eprintln!(
        "{label}, {cycles} cycles: outcomes {outcomes:?}; {exhausted} with the retries exhausted\n  \
         driver: {} MOVEs; device: {:?}\n  link: {:?}\n  faults: {:?}",
        commands.len(),
        lock_dev(&rig.dev).counters(),
        rig.link_stats(),
        rig.fault_stats()
    );
    Run {
        outcomes,
        exhausted,
        commands,
        joints: rig.joints(),
    }
}

/// Seed of the twin both link-quality tests use.
const TWIN: u64 = 22;
const NOISY: FaultConfig = FaultConfig {
    corrupt_p: 0.01,
    drop_line_q: 0.01,
    delay_ms: 0,
    stall: None,
    disconnect_after_bytes: None,
    spare_estop: true,
    seed: 77,
};

#[test]
fn clean_link_cycles_pick_and_place_without_a_link_fault() {
    let mut rig = Rig::new(TWIN, FaultConfig::default(), LinkOptions::default(), None);
    let run = run_cycles(&mut rig, 4, "clean link");
    let stats = rig.link_stats();
    let dev = lock_dev(&rig.dev);
    // open loop, the twin's picks do not all succeed (README: known
    // limits), but none of these cycles may end in a fault
    assert_eq!(run.exhausted, 0);
    assert!(
        run.outcomes.iter().all(|o| non_fault(*o)),
        "{:?}",
        run.outcomes
    );
    assert!(
        run.outcomes.contains(&Outcome::Success),
        "{:?}",
        run.outcomes
    );
    // a clean link needs no second try
    assert_eq!(stats.retransmissions, 0, "{stats:?}");
    assert_eq!(stats.naks, 0, "{stats:?}");
    assert_eq!(stats.inferred_dones, 0, "{stats:?}");
    assert!(stats.heartbeats > 0, "{stats:?}");
    // every MOVE the driver ran was executed once, in order, and ran in full
    let drive = rig.drive.borrow();
    assert!(drive.moves.iter().all(|(c, r)| r.as_ref() == Ok(c)));
    assert_eq!(dev.counters().moves as usize, drive.moves.len());
    assert_eq!(dev.executed_moves(), &rig.sent_seqs()[..]);
    assert_eq!(dev.state(), DeviceState::Idle);
    assert_eq!(drive.estops, 0);
}

/// The delivery figure, for whole cycles: 1 % of the bytes corrupted
/// and 1 % of the lines dropped, both ways. With 1 % of the bytes corrupted
/// a request and its answer fail about a third of the time, so this link
/// allows 12 retransmissions (as `link_sim`'s thousand-move test does). No
/// MOVE is lost or run twice, and the cell cannot tell the noise from a
/// clean line: the same twin runs the same moves to the same outcomes and
/// ends at the same true pose as over a clean link.
#[test]
fn noisy_link_cycles_run_every_move_exactly_once() {
    let cycles = 10;
    let opts = LinkOptions {
        retries: 12,
        ..LinkOptions::default()
    };
    let mut rig = Rig::new(TWIN, NOISY, opts.clone(), None);
    let run = run_cycles(&mut rig, cycles, "noisy link");
    let stats = rig.link_stats();
    let fstats = rig.fault_stats();
    let dev = lock_dev(&rig.dev);
    let c = dev.counters();
    let drive = rig.drive.borrow();
    assert_eq!(run.exhausted, 0, "{:?}", run.outcomes);
    // the faults really happened and were recovered from
    assert!(fstats.corrupted > 200, "{fstats:?}");
    assert!(fstats.dropped_lines > 10, "{fstats:?}");
    assert!(stats.retransmissions > 100, "{stats:?}");
    assert!(c.retransmissions > 0 && c.naks > 0, "{c:?}");
    // no MOVE lost, none run twice: the device executed exactly the MOVEs
    // the host sent (retransmissions answered from memory), in order, one
    // per command of the driver
    assert_eq!(dev.executed_moves(), &rig.sent_seqs()[..]);
    assert_eq!(c.moves as usize, drive.moves.len());
    assert!(drive.moves.iter().all(|(c, r)| r.as_ref() == Ok(c)));
    // the same cell over a clean link
    let mut clean = Rig::new(TWIN, FaultConfig::default(), opts, None);
    let base = run_cycles(&mut clean, cycles, "clean twin");
    assert_same_run(&run, &base);
    assert!(
        run.outcomes.contains(&Outcome::Success),
        "{:?}",
        run.outcomes
    );
}

/// The same noise with the shipped link settings (5 retransmissions): now
/// and then every copy of a request or its answer is damaged and the link
/// gives up. Such a cycle ends in a link fault with the cell faulted, and no
/// MOVE is ever run twice; the operator re-homes and the next cycle runs.
#[test]
fn noisy_link_with_the_shipped_retries_faults_only_when_they_run_out() {
    // enough cycles that the retries run out at least once whatever the
    // cell's moves are: at 1 % noise they run out in bursts (about one
    // cycle in three or four with the old dead reckoning; with the pose
    // estimator's moves 6 of 60 did, none of them in the first 44)
    let cycles = 60;
    let opts = LinkOptions::from_config(&cfg().serial);
    assert_eq!(opts.retries, 5);
    let mut rig = Rig::new(TWIN, NOISY, opts, None);
    let run = run_cycles(&mut rig, cycles, "shipped retries");
    let dev = lock_dev(&rig.dev);
    let c = dev.counters();
    let drive = rig.drive.borrow();
    // the retries do run out, so the fault path is exercised
    assert!(run.exhausted >= 1, "{:?}", run.outcomes);
    assert!(run.exhausted < cycles, "{:?}", run.outcomes);
    // none run twice, none that nobody sent; a MOVE missing on the device
    // can only be one whose every copy was lost, ending its cycle
    let missing = unexecuted(dev.executed_moves(), &rig.sent_seqs());
    assert!(missing <= run.exhausted, "{missing} MOVEs lost");
    let ok = drive.moves.iter().filter(|(_, r)| r.is_ok()).count();
    assert!(ok <= c.moves as usize && c.moves as usize <= drive.moves.len());
}

/// Checks common to every fault that ends a cycle mid-move.
fn assert_stopped_for_good(rig: &mut Rig, r: &CycleReport, outcome: Outcome, state: CellState) {
    assert_eq!(r.outcome, outcome, "{}", describe(r));
    assert_eq!(rig.cycle.state(), state);
    assert!(rig.cycle.pose().is_none(), "the pose must be forgotten");
    let (_, moves_then) = rig.tap.borrow().injected.expect("the fault was injected");
    // the move in flight was the last one the driver was asked for
    let drive = rig.drive.borrow();
    let (_, last) = drive.moves.last().expect("a move ran");
    assert!(last.is_err(), "the failing move is the last: {last:?}");
    assert!(
        drive.moves[..drive.moves.len() - 1]
            .iter()
            .all(|(_, r)| r.is_ok())
    );
    assert!(drive.motors_off >= 1, "motors off was asked for");
    drop(drive);
    // no MOVE line at all left the host after the fault
    assert_eq!(
        rig.tap.borrow().moves.len(),
        moves_then,
        "a MOVE was sent after the fault"
    );
    // the fault came mid-move: the device had accepted the failing MOVE,
    // and it had executed every MOVE sent, each once
    let sent = rig.sent_seqs();
    assert_eq!(lock_dev(&rig.dev).executed_moves(), &sent[..]);
    let msg = r.message.clone().expect("one message for the operator");
    assert!(!msg.contains('\n'), "one line: {msg}");
    // the motors are off once the device's watchdog has had its time, and
    // stay off: the arm stands still
    rig.idle(1_000);
    let st = lock_dev(&rig.dev).state();
    assert_ne!(st, DeviceState::Moving);
    let j0 = rig.joints();
    rig.idle(5_000);
    assert_eq!(rig.joints(), j0, "the arm moved with its motors off");
    // a new cycle without re-homing sends nothing
    let moves_before = lock_dev(&rig.dev).counters().moves;
    let r2 = rig.cycle.run_cycle();
    assert_ne!(r2.outcome, Outcome::Success);
    assert_eq!(r2.moves, 0);
    assert_eq!(lock_dev(&rig.dev).counters().moves, moves_before);
    assert_eq!(rig.tap.borrow().moves.len(), moves_then);
}

/// A trigger on the second long move (the pick motion's descent or later).
fn mid_move(inject: Inject) -> Option<Trigger> {
    Some(Trigger {
        inject,
        min_ms: 800,
        nth: 1,
        after_ms: 300,
    })
}

/// One cycle on a twin drawn from `seed` with `inject` coming mid-move;
/// checks what every such fault must leave behind and returns the rig and
/// the operator's message.
fn fault_mid_move(seed: u64, inject: Inject, outcome: Outcome, state: CellState) -> (Rig, String) {
    let mut rig = Rig::new(
        seed,
        FaultConfig::default(),
        LinkOptions::default(),
        mid_move(inject),
    );
    let r = rig.cycle.run_cycle();
    assert_stopped_for_good(&mut rig, &r, outcome, state);
    let msg = r.message.unwrap_or_default();
    eprintln!(
        "{inject:?}: {} ({} moves): {msg}",
        outcome.as_str(),
        r.moves
    );
    (rig, msg)
}

/// After the operator has cleared the device, re-homed and confirmed, the
/// cell runs a cycle again.
fn recovers(rig: &mut Rig, last: Outcome) {
    rig.recover(last);
    assert_eq!(rig.cycle.state(), CellState::Ready);
    let r = rig.cycle.run_cycle();
    assert!(non_fault(r.outcome), "{}", describe(&r));
    assert!(r.moves > 0);
}

const LINK_FAULTED: CellState = CellState::Faulted {
    outcome: Outcome::LinkFault,
};

#[test]
fn a_cut_cable_mid_move_is_a_link_fault_and_the_device_watchdog_stops_the_motors() {
    let (rig, msg) = fault_mid_move(23, Inject::Stall, Outcome::LinkFault, LINK_FAULTED);
    assert!(msg.contains(PORT) && msg.contains("link fault"), "{msg}");
    // the host's STOP never arrived: the device's watchdog switched the
    // motors off and latched its fault
    assert_eq!(lock_dev(&rig.dev).state(), DeviceState::Fault);
    // The product's own fault injector, stalling the line at the same
    // instant for a minute, does the same to the same twin.
    let (at, _) = rig.tap.borrow().injected.expect("injected");
    let stall = FaultConfig {
        stall: Some((at, 60_000)),
        ..FaultConfig::default()
    };
    let mut again = Rig::new(23, stall, LinkOptions::default(), None);
    let r = again.cycle.run_cycle();
    assert_eq!(r.outcome, Outcome::LinkFault);
    assert_eq!(r.message.as_deref(), Some(&msg[..]));
    assert_eq!(again.cycle.state(), LINK_FAULTED);
    assert_eq!(
        again.drive.borrow().moves.len(),
        rig.drive.borrow().moves.len()
    );
    again.idle(1_000);
    assert_eq!(lock_dev(&again.dev).state(), DeviceState::Fault);
    assert_eq!(
        lock_dev(&again.dev).executed_moves(),
        lock_dev(&rig.dev).executed_moves()
    );
}

#[test]
fn a_port_gone_mid_move_is_a_link_fault_naming_the_port() {
    let (rig, msg) = fault_mid_move(24, Inject::Unplug, Outcome::LinkFault, LINK_FAULTED);
    assert!(msg.contains(PORT) && msg.contains("port gone"), "{msg}");
    assert_eq!(lock_dev(&rig.dev).state(), DeviceState::Fault);
}

#[test]
fn a_device_reset_mid_move_forgets_the_pose_and_sends_no_more_moves() {
    let faulted = CellState::Faulted {
        outcome: Outcome::DeviceReset,
    };
    let (mut rig, msg) = fault_mid_move(25, Inject::Reboot, Outcome::DeviceReset, faulted);
    assert!(msg.contains("reset") && msg.contains("BOOT"), "{msg}");
    // the reset stopped the motors; nothing is latched after a BOOT
    assert_eq!(lock_dev(&rig.dev).state(), DeviceState::Idle);
    recovers(&mut rig, Outcome::DeviceReset);
}

#[test]
fn an_estop_on_the_device_mid_move_latches_and_leaves_the_motors_off() {
    let (mut rig, msg) =
        fault_mid_move(26, Inject::DeviceEStop, Outcome::EStop, CellState::EStopped);
    assert!(msg.contains("emergency stop"), "{msg}");
    // the host sent the e-stop byte too, and the device stays latched
    assert!(rig.drive.borrow().estops >= 1);
    assert!(rig.tap.borrow().estops >= 1);
    assert_eq!(lock_dev(&rig.dev).state(), DeviceState::Estop);
    // only clearing the e-stop and re-homing make the cell move again
    recovers(&mut rig, Outcome::EStop);
}

#[test]
fn a_host_that_stops_talking_mid_move_gets_the_watchdog_outcome() {
    let faulted = CellState::Faulted {
        outcome: Outcome::Watchdog,
    };
    let (rig, msg) = fault_mid_move(27, Inject::HostPause(800), Outcome::Watchdog, faulted);
    assert!(msg.contains("watchdog"), "{msg}");
    // the device's DONE said WATCHDOG and its fault is latched
    assert_eq!(lock_dev(&rig.dev).state(), DeviceState::Fault);
    let drive = rig.drive.borrow();
    let (cmd, ran) = drive.moves.last().unwrap();
    assert!(
        matches!(ran, Err((Kind::Watchdog, text)) if text.starts_with(PORT)),
        "{ran:?}"
    );
    assert!(cmd.iter().map(|m| m.abs()).max().unwrap() >= 800);
}

/// Every fault's operator message names the port, as the link fault's does
/// ("link fault: faulty-sim: ..."), so the operator knows which arm stopped.
#[test]
fn every_fault_message_names_the_port() {
    let cases = [
        (
            Inject::Reboot,
            Outcome::DeviceReset,
            CellState::Faulted {
                outcome: Outcome::DeviceReset,
            },
        ),
        (Inject::DeviceEStop, Outcome::EStop, CellState::EStopped),
        (
            Inject::HostPause(800),
            Outcome::Watchdog,
            CellState::Faulted {
                outcome: Outcome::Watchdog,
            },
        ),
    ];
    for (inject, outcome, state) in cases {
        let (_, msg) = fault_mid_move(28, inject, outcome, state);
        assert!(msg.contains(PORT), "{inject:?}: {msg}");
    }
}

/// A reset while the host looks at the table (between two motions, no move
/// running): the next request meets the BOOT, and the cell ends the cycle
/// as a device reset without the rebooted device running any MOVE.
#[test]
fn a_device_reset_between_moves_runs_no_move_on_the_rebooted_device() {
    let mut rig = Rig::new(25, FaultConfig::default(), LinkOptions::default(), None);
    // look 2 is the pick's confirmation, between the pick and the next motion
    rig.cycle.eyes_mut().reboot_at_look = Some((2, rig.dev.clone()));
    let r = rig.cycle.run_cycle();
    assert_eq!(rig.cycle.eyes().looks, 2, "{}", describe(&r));
    assert_eq!(r.outcome, Outcome::DeviceReset, "{}", describe(&r));
    assert_eq!(
        rig.cycle.state(),
        CellState::Faulted {
            outcome: Outcome::DeviceReset
        }
    );
    let sent = rig.sent_seqs();
    let d = lock_dev(&rig.dev);
    eprintln!(
        "reset between moves: {}; host sent {} MOVEs, device ran {}",
        describe(&r),
        sent.len(),
        d.counters().moves
    );
    // every MOVE the device ran came before the reset and ran to its DONE
    let drive = rig.drive.borrow();
    let ok = drive.moves.iter().filter(|(_, r)| r.is_ok()).count();
    assert_eq!(
        d.counters().moves as usize,
        ok,
        "the rebooted device ran a MOVE"
    );
    assert_eq!(d.state(), DeviceState::Idle);
}

/// A slow line (answers arrive 80 ms late, past the 67 ms response
/// timeout): every request is sent again before its answer comes, and the
/// device answers the copies from memory. The cell cannot tell: the same
/// outcomes, commands and final pose as over a fast line.
#[test]
fn a_slow_link_answered_after_the_timeout_runs_the_same_cycles() {
    let cycles = 6;
    let slow = FaultConfig {
        delay_ms: 80,
        ..FaultConfig::default()
    };
    let mut rig = Rig::new(TWIN, slow, LinkOptions::default(), None);
    let run = run_cycles(&mut rig, cycles, "slow link");
    let stats = rig.link_stats();
    let dev = lock_dev(&rig.dev);
    assert_eq!(run.exhausted, 0, "{:?}", run.outcomes);
    assert!(stats.retransmissions >= stats.requests / 2, "{stats:?}");
    assert!(dev.counters().retransmissions > 0);
    assert_eq!(dev.executed_moves(), &rig.sent_seqs()[..]);
    let mut fast = Rig::new(TWIN, FaultConfig::default(), LinkOptions::default(), None);
    let base = run_cycles(&mut fast, cycles, "fast link");
    assert_same_run(&run, &base);
}

/// A line that can also corrupt a byte into the e-stop byte 0x18 (as a
/// real one can): the device takes the emergency stop, fail-safe. Such a
/// cycle ends as an e-stop with the cell in `EStopped` and the device
/// latched, never as a fault of another kind, and no MOVE runs after it.
#[test]
fn a_noisy_link_that_makes_an_estop_byte_stops_the_cell_safely() {
    let noisy = FaultConfig {
        spare_estop: false,
        seed: 5,
        ..NOISY
    };
    let opts = LinkOptions {
        retries: 12,
        ..LinkOptions::default()
    };
    let mut rig = Rig::new(TWIN, noisy, opts, None);
    let mut outcomes = Vec::new();
    for k in 0..12 {
        if let Some(&last) = outcomes.last() {
            if rig.cycle.state() == CellState::Ready {
                rig.tidy(last);
            } else {
                rig.recover(last);
            }
        }
        let sent_before = rig.sent_seqs().len();
        let r = rig.cycle.run_cycle();
        outcomes.push(r.outcome);
        if non_fault(r.outcome) {
            continue;
        }
        assert_eq!(r.outcome, Outcome::EStop, "cycle {k}: {}", describe(&r));
        assert_eq!(rig.cycle.state(), CellState::EStopped);
        assert_eq!(lock_dev(&rig.dev).state(), DeviceState::Estop);
        // the device took it during the cycle's last MOVE, or refused that
        // MOVE as latched: nothing was sent after it
        let drive = rig.drive.borrow();
        let (_, last) = drive.moves.last().expect("a move");
        assert!(matches!(last, Err((Kind::EStop, _))), "cycle {k}: {last:?}");
        let sent = rig.sent_seqs().len();
        assert_eq!(sent - sent_before, r.moves, "cycle {k}");
    }
    let estops = outcomes.iter().filter(|o| **o == Outcome::EStop).count();
    eprintln!("e-stop byte from noise: outcomes {outcomes:?}; {estops} e-stops");
    assert!(estops >= 1, "{outcomes:?}");
    // only a MOVE refused as latched may be missing on the device
    let missing = unexecuted(lock_dev(&rig.dev).executed_moves(), &rig.sent_seqs());
    assert!(missing <= estops, "{missing} MOVEs not run");
}
