//! The digital twin of the cell: the table and its objects (`world`), the
//! simulated arm and device, and the simulated camera. Nothing here is used
//! on a real-hardware code path; the controller only learns about the twin
//! through the same interfaces a real cell offers (serial bytes, frames).

pub mod arm;
pub mod camera;
pub mod device;
pub mod dryrun;
pub mod firmware;
pub mod live;
pub mod probe;
pub mod scenes;
pub mod stream;
pub mod world;
