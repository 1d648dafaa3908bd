//! The simulated device byte for byte, as a person with a serial terminal
//! (or the firmware's tests) would see it: exact lines for the handshake,
//! refusals, events and their order.

#![cfg(feature = "sim")]

use pickcell::config::CellConfig;
use pickcell::link::protocol::{self, Request};
use pickcell::sim::device::{DeviceConfig, SimDevice, new_cell};

fn dev() -> SimDevice {
    let c = CellConfig::default_cell().unwrap();
    SimDevice::new(new_cell(&c, 1), DeviceConfig::from_cell(&c, 1.0), 0)
}

fn send(d: &mut SimDevice, seq: u8, r: Request, now: u64) -> String {
    d.receive(&protocol::encode_request(seq, &r), now);
    String::from_utf8(d.take_output()).unwrap()
}

fn framed(body: &str) -> String {
    String::from_utf8(protocol::frame(body)).unwrap()
}

#[test]
fn boot_then_hello_then_a_move_and_its_done() {
    let mut d = dev();
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        "\n".to_string() + &framed("! BOOT PICKCELL 1 sim-0.1.0")
    );
    assert_eq!(
        send(&mut d, 1, Request::Hello, 0),
        framed("@1 OK PICKCELL 1 sim-0.1.0 5 10000 500")
    );
    assert_eq!(
        send(&mut d, 2, Request::Move([300, -200, 0, 0, 0]), 10),
        framed("@2 OK")
    );
    assert_eq!(
        send(&mut d, 3, Request::Status, 110),
        framed("@3 OK MOVING 200 -100 0 0 0")
    );
    d.poll(310);
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        framed("! DONE 2 300 -200 0 0 0 OK")
    );
    assert_eq!(
        send(&mut d, 4, Request::Status, 311),
        framed("@4 OK IDLE 0 0 0 0 0")
    );
    // a MOVE of zeros ends at once
    assert_eq!(
        send(&mut d, 5, Request::Move([0; 5]), 320),
        framed("@5 OK") + &framed("! DONE 5 0 0 0 0 0 OK")
    );
}

#[test]
fn refusals_and_naks() {
    let mut d = dev();
    d.take_output();
    send(&mut d, 1, Request::Hello, 0);
    // BUSY while moving, nothing else runs
    send(&mut d, 2, Request::Move([1000, 0, 0, 0, 0]), 0);
    assert_eq!(
        send(&mut d, 3, Request::Move([0, 10, 0, 0, 0]), 10),
        framed("@3 ERR 5 BUSY")
    );
    // RANGE from the line itself
    d.receive(b"@4 MOVE 0 0 10001 0 0*", 20);
    d.receive(
        format!("{:04X}\n", protocol::crc16(b"@4 MOVE 0 0 10001 0 0")).as_bytes(),
        20,
    );
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        framed("@4 ERR 4 RANGE")
    );
    // bad CRC, overlong, unknown verb
    d.receive(b"@5 PING*0000\n", 30);
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        framed("! NAK 1 CRC")
    );
    d.receive(&[b'A'; 120], 30);
    d.receive(b"\n", 30);
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        framed("! NAK 8 TOOLONG")
    );
    d.receive(&protocol::frame("@6 JUMP"), 40);
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        framed("@6 ERR 3 UNKNOWN")
    );
    assert_eq!(d.counters().moves, 1);
    assert_eq!(d.counters().naks, 2);
}

#[test]
fn estop_byte_latches_until_reset() {
    let mut d = dev();
    d.take_output();
    send(&mut d, 1, Request::Hello, 0);
    send(&mut d, 2, Request::Move([0, 0, 1000, 0, 0]), 0);
    d.receive(&[0x18], 250);
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        framed("! ESTOP") + &framed("! DONE 2 0 0 250 0 0 ESTOP")
    );
    assert_eq!(
        send(&mut d, 3, Request::Status, 260),
        framed("@3 OK ESTOP 0 0 0 0 0")
    );
    assert_eq!(
        send(&mut d, 4, Request::Move([10, 0, 0, 0, 0]), 270),
        framed("@4 ERR 6 ESTOP")
    );
    assert_eq!(send(&mut d, 5, Request::Reset, 280), framed("@5 OK"));
    assert_eq!(
        send(&mut d, 6, Request::Move([10, 0, 0, 0, 0]), 290),
        framed("@6 OK")
    );
}

#[test]
fn watchdog_fault_then_done_then_refusals_until_reset() {
    let mut d = dev();
    d.take_output();
    send(&mut d, 1, Request::Hello, 0);
    send(&mut d, 2, Request::Move([0, 0, 0, 2000, 0]), 100);
    // a PING at 400 keeps it alive until 900
    assert_eq!(send(&mut d, 3, Request::Ping, 400), framed("@3 OK"));
    d.poll(899);
    assert_eq!(d.take_output(), b"");
    d.poll(1000);
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        framed("! FAULT WATCHDOG") + &framed("! DONE 2 0 0 0 800 0 WATCHDOG")
    );
    assert_eq!(
        send(&mut d, 4, Request::Move([10, 0, 0, 0, 0]), 1000),
        framed("@4 ERR 7 FAULT")
    );
    assert_eq!(send(&mut d, 5, Request::Reset, 1001), framed("@5 OK"));
    assert_eq!(
        send(&mut d, 6, Request::Status, 1002),
        framed("@6 OK IDLE 0 0 0 0 0")
    );
}

#[test]
fn stop_and_led_and_sim_verbs() {
    let mut d = dev();
    d.take_output();
    send(&mut d, 1, Request::Hello, 0);
    send(&mut d, 2, Request::Move([500, 0, 0, 0, 0]), 0);
    assert_eq!(
        send(&mut d, 3, Request::Stop, 120),
        framed("@3 OK") + &framed("! DONE 2 120 0 0 0 0 STOPPED")
    );
    assert_eq!(send(&mut d, 4, Request::Led(true), 130), framed("@4 OK"));
    assert!(d.led());
    let pose = send(&mut d, 5, Request::Sim(protocol::SimVerb::Pose), 140);
    assert!(pose.starts_with("@5 OK "), "{pose}");
    assert_eq!(pose.split(' ').count(), 2 + 8);
    assert_eq!(
        send(&mut d, 6, Request::Sim(protocol::SimVerb::Count), 150),
        framed("@6 OK 1 0 0")
    );
}

/// BOOT starts with a '\n' of its own, so a line the reset cut off ends
/// there; after a boot every request but HELLO is refused `ERR 9
/// NOSESSION` (a retransmitted MOVE must not run on a device that forgot
/// its seq); the e-stop byte works without a session.
#[test]
fn boot_starts_a_line_and_nothing_but_hello_runs_before_hello() {
    let mut d = dev();
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        "\n".to_string() + &framed("! BOOT PICKCELL 1 sim-0.1.0")
    );
    assert_eq!(
        send(&mut d, 2, Request::Move([100, 0, 0, 0, 0]), 0),
        framed("@2 ERR 9 NOSESSION")
    );
    assert_eq!(
        send(&mut d, 3, Request::Status, 1),
        framed("@3 ERR 9 NOSESSION")
    );
    assert_eq!(
        send(&mut d, 4, Request::Stop, 2),
        framed("@4 ERR 9 NOSESSION")
    );
    assert_eq!(d.counters().moves, 0);
    // the decoder's refusals come first
    d.receive(&protocol::frame("@5 JUMP"), 3);
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        framed("@5 ERR 3 UNKNOWN")
    );
    d.receive(&[0x18], 4);
    assert_eq!(
        String::from_utf8(d.take_output()).unwrap(),
        framed("! ESTOP")
    );
    assert_eq!(
        send(&mut d, 6, Request::Hello, 5),
        framed("@6 OK PICKCELL 1 sim-0.1.0 5 10000 500")
    );
    assert_eq!(
        send(&mut d, 7, Request::Move([10, 0, 0, 0, 0]), 6),
        framed("@7 ERR 6 ESTOP")
    );
    // a reset ends the session again
    d.reboot(10);
    d.take_output();
    assert_eq!(
        send(&mut d, 8, Request::Ping, 11),
        framed("@8 ERR 9 NOSESSION")
    );
}

/// PROTOCOL.md: only RESET clears a latch; a reset of the chip does not.
#[test]
fn a_reboot_keeps_the_estop_and_fault_latches_until_reset() {
    let mut d = dev();
    d.take_output();
    send(&mut d, 1, Request::Hello, 0);
    send(&mut d, 2, Request::Move([1000, 0, 0, 0, 0]), 0);
    d.receive(&[0x18], 50);
    d.take_output();
    d.reboot(100);
    d.take_output();
    send(&mut d, 3, Request::Hello, 110);
    assert_eq!(
        send(&mut d, 4, Request::Status, 120),
        framed("@4 OK ESTOP 0 0 0 0 0")
    );
    assert_eq!(
        send(&mut d, 5, Request::Move([10, 0, 0, 0, 0]), 130),
        framed("@5 ERR 6 ESTOP")
    );
    assert_eq!(send(&mut d, 6, Request::Reset, 140), framed("@6 OK"));
    d.reboot(150);
    d.take_output();
    send(&mut d, 7, Request::Hello, 160);
    assert_eq!(
        send(&mut d, 8, Request::Status, 170),
        framed("@8 OK IDLE 0 0 0 0 0")
    );
    // a watchdog FAULT survives a reset too
    send(&mut d, 9, Request::Move([2000, 0, 0, 0, 0]), 200);
    d.poll(800);
    d.take_output();
    d.reboot(900);
    d.take_output();
    send(&mut d, 10, Request::Hello, 910);
    assert_eq!(
        send(&mut d, 11, Request::Status, 920),
        framed("@11 OK FAULT 0 0 0 0 0")
    );
    assert_eq!(
        send(&mut d, 12, Request::Move([10, 0, 0, 0, 0]), 930),
        framed("@12 ERR 7 FAULT")
    );
}
