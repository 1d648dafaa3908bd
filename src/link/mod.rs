//! The serial link to the arm's device: the protocol codec (pure), the
//! `ArmLink` client (seq numbers, retransmission, heartbeat, events), the
//! byte transports it runs over (serial port, pty, in-memory pipe, fault
//! injection), and the clock it takes time from.

pub mod client;
pub mod clock;
pub mod protocol;
pub mod transport;
