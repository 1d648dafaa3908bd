//! The simulated camera as a frame source.

use super::SimCamera;
use crate::arm::Joints;
use crate::sim::world::World;
use crate::vision::{Frame, FrameSource, VisionError};

/// A [`FrameSource`] over the simulated camera: renders `world` (with the arm
/// at `arm`) each call, with a new frame seed, so lighting and noise change.
pub struct SimFrames {
    pub camera: SimCamera,
    pub world: World,
    pub arm: Option<Joints>,
    /// frames to deliver (None: endless)
    pub limit: Option<u64>,
    pub seed: u64,
    /// virtual time between frames (ms)
    pub frame_interval_ms: f64,
    index: u64,
}

/// The noise seed of frame `frame` of a source seeded `seed`: every frame
/// source of the simulated camera draws its noise from this.
pub fn frame_seed(seed: u64, frame: u64) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(frame)
}

impl SimFrames {
    pub fn new(camera: SimCamera, world: World, arm: Option<Joints>, seed: u64) -> SimFrames {
        SimFrames {
            camera,
            world,
            arm,
            limit: None,
            seed,
            frame_interval_ms: 1000.0 / 30.0,
            index: 0,
        }
    }
}

impl FrameSource for SimFrames {
    fn next_frame(&mut self) -> Result<Option<Frame>, VisionError> {
        if self.limit.is_some_and(|l| self.index >= l) {
            return Ok(None);
        }
        let i = self.index;
        self.index += 1;
        let m = self
            .camera
            .render(&self.world, self.arm.as_ref(), frame_seed(self.seed, i))?;
        Frame::new(m, i, i as f64 * self.frame_interval_ms, "sim").map(Some)
    }
}
