//! Vision: localizers that turn camera frames into object detections.
//! (Temporary module file of the `unet` branch; replaced by the `vision`
//! branch's mod.rs at merge.)

pub mod circles;
pub mod dataset;
pub mod eval;
pub mod targets;
