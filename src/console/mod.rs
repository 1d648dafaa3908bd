//! The operator's console (`pickcell serve`): a local web page that shows
//! the live camera picture with what the controller found and decided, the
//! arm's estimate, the device's state and the link's health, the cycle
//! table and its timing, the alarms and the calibration in use, and that
//! starts, pauses and stops the cell and sends the e-stop (docs/console.md).
//!
//! [`hub`] keeps what is shown and broadcasts each change; [`server`] is
//! the web server. Neither moves the arm: the controller of `serve` runs
//! the cell and takes the pages' requests between cycles, except the
//! e-stop, which the server sends itself at once.

pub mod hub;
pub mod server;
