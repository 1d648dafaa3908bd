//! The simulated camera looking at the twin, live: the frame source of the
//! dry run and of the tests that put the cell's eyes on the twin.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::sim::arm::SimCell;
use crate::sim::camera::SimCamera;
use crate::vision::{Frame, FrameSource, VisionError};

/// The simulated camera looking at the twin: each frame renders the twin's
/// true table and arm at the moment it is taken.
pub struct LiveSimCamera {
    pub camera: SimCamera,
    pub cell: Arc<Mutex<SimCell>>,
    pub seed: u64,
    /// the frames' origin (`sim` unless told): a second view of the same
    /// camera names itself, so that every frame's name is its own
    pub origin: String,
    index: u64,
    t0: Instant,
}

impl LiveSimCamera {
    pub fn new(camera: SimCamera, cell: Arc<Mutex<SimCell>>, seed: u64) -> Self {
        LiveSimCamera {
            camera,
            cell,
            seed,
            origin: "sim".into(),
            index: 0,
            t0: Instant::now(),
        }
    }
}

impl FrameSource for LiveSimCamera {
    fn next_frame(&mut self) -> Result<Option<Frame>, VisionError> {
        let (world, arm) = {
            let c = self.cell.lock().unwrap_or_else(|p| p.into_inner());
            (c.world.clone(), c.true_joints())
        };
        let i = self.index;
        self.index += 1;
        let m = self.camera.render(
            &world,
            Some(&arm),
            crate::sim::camera::frame_seed(self.seed, i),
        )?;
        Frame::new(m, i, self.t0.elapsed().as_secs_f64() * 1000.0, &self.origin).map(Some)
    }
}
