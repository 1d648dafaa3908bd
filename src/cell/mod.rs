//! The cell: the state machine that orchestrates a pick cycle (`state`, pure)
//! and the parts that carry it out.

pub mod arm_view;
pub mod cycle;
pub mod drive;
pub mod eyes;
pub mod gate;
pub mod marker_cal;
pub mod marker_plan;
pub mod measure;
pub mod operator_probe;
pub mod ports;
pub mod servo;
pub mod state;
