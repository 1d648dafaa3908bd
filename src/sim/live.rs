//! The simulated camera looking at the twin, live: the frame source of the
//! dry run and of the tests that put the cell's eyes on the twin.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::arm::Joints;
use crate::sim::arm::SimCell;
use crate::sim::camera::SimCamera;
use crate::sim::world::World;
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
    /// the twin as the last frame showed it
    last: Option<(World, Joints)>,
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
            last: None,
        }
    }

    /// The twin now: its table and its arm's true pose.
    fn scene(&self) -> (World, Joints) {
        let c = self.cell.lock().unwrap_or_else(|p| p.into_inner());
        (c.world.clone(), c.true_joints())
    }

    fn render(&mut self, scene: (World, Joints)) -> Result<Frame, VisionError> {
        let i = self.index;
        self.index += 1;
        let m = self.camera.render(
            &scene.0,
            Some(&scene.1),
            crate::sim::camera::frame_seed(self.seed, i),
        )?;
        self.last = Some(scene);
        Frame::new(m, i, self.t0.elapsed().as_secs_f64() * 1000.0, &self.origin)
    }

    /// A frame only when the twin has changed since this camera's last one
    /// (a part moved, the arm moved): a still twin would render to the same
    /// picture, up to its noise. For a live view, that need not show the
    /// same scene again; the cell's looks take [`FrameSource::next_frame`].
    pub fn frame_if_changed(&mut self) -> Result<Option<Frame>, VisionError> {
        let scene = self.scene();
        if self.last.as_ref() == Some(&scene) {
            return Ok(None);
        }
        self.render(scene).map(Some)
    }
}

impl FrameSource for LiveSimCamera {
    fn next_frame(&mut self) -> Result<Option<Frame>, VisionError> {
        let scene = self.scene();
        self.render(scene).map(Some)
    }
}
