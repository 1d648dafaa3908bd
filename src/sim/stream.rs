//! The simulated camera served the way a cell's IP camera is: over HTTP on
//! a local port, so that `pick` in another process looks at the twin
//! exactly as it would at a real camera (`sim-device --camera-stream`).
//!
//! - `GET /frame.jpg`: one JPEG of the twin's table and arm as they are at
//!   the moment of the request (the snapshot URL most IP cameras offer);
//!   `GET /frame.png` the same without JPEG's loss;
//! - `GET /stream.mjpg`: the same, as an MJPEG stream (multipart JPEG, a
//!   few frames a second) for a browser or a video player.
//!
//! The twin's operator works between the cell's pictures (`/frame.jpg`;
//! the stream's frames are only watched), as the dry run's does between
//! cycles: after the picture that shows a part newly placed at the place
//! spot (the cell's place confirmation) the operator empties the spot; when
//! no part is left to pick, or after a third picture in a row with the arm
//! not moving from home (the cell found nothing it could take), it lays a
//! new set on the table, drawn as the dry run's operator draws them.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use opencv::core::{Vector, VectorToVec};
use opencv::imgcodecs;
use rand_chacha::ChaCha8Rng;

use crate::config::CellConfig;
use crate::sim::arm::SimCell;
use crate::sim::camera::SimCamera;
use crate::sim::world::{ScatterOptions, World};

/// Why the camera server did not start.
#[derive(Debug, thiserror::Error)]
pub enum StreamError {
    #[error("camera stream: cannot listen on {addr}")]
    Bind {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("camera stream: cannot start its thread: {0}")]
    Thread(std::io::Error),
}

/// A running camera server; stops when dropped.
pub struct CameraServer {
    pub addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for CameraServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The camera, the twin and the operator behind the server.
struct Scene {
    cfg: CellConfig,
    camera: SimCamera,
    cell: Arc<Mutex<SimCell>>,
    scatter: ScatterOptions,
    rng: ChaCha8Rng,
    seed: u64,
    frames: u64,
    /// parts at the place spot in the last picture
    placed_seen: usize,
    /// the arm's true joints at the last picture, and how many pictures in
    /// a row it has not moved between
    last_arm: Option<[f64; 5]>,
    still: u32,
}

fn lock(c: &Arc<Mutex<SimCell>>) -> std::sync::MutexGuard<'_, SimCell> {
    c.lock().unwrap_or_else(|p| p.into_inner())
}

impl Scene {
    /// One JPEG of the twin now; then, for the cell's own pictures
    /// (`operator`), the operator's turn.
    fn picture(&mut self, operator: bool, ext: &str) -> Option<Vec<u8>> {
        let (world, arm) = {
            let c = lock(&self.cell);
            (c.world.clone(), c.true_joints())
        };
        let i = self.frames;
        self.frames += 1;
        let img = self
            .camera
            .render(
                &world,
                Some(&arm),
                crate::sim::camera::frame_seed(self.seed, i),
            )
            .ok()?;
        let mut buf = Vector::<u8>::new();
        let params = Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, 95]);
        imgcodecs::imencode(ext, &img, &mut buf, &params).ok()?;
        if !operator {
            return Some(buf.to_vec());
        }
        // the operator, between the cell's pictures
        let mut c = lock(&self.cell);
        let placed = world.at_place(&self.cfg);
        let home = self.cfg.home.to_array();
        let near_home = arm
            .to_array()
            .iter()
            .zip(home)
            .take(4)
            .all(|(a, h)| (a - h).abs() < 10f64.to_radians());
        // the cell looked three times in a row without moving the arm from
        // home (its place confirmation, a cycle that found nothing it could
        // take, the next one's look): what is left it cannot take
        let a = arm.to_array();
        self.still = if self.last_arm == Some(a) {
            self.still + 1
        } else {
            0
        };
        self.last_arm = Some(a);
        if placed > self.placed_seen {
            // that picture showed the new part at the place spot
            c.world.empty_place_spot(&self.cfg);
            self.placed_seen = 0;
        } else {
            self.placed_seen = placed;
        }
        let held = c.world.objects.iter().any(|o| o.held);
        if !held && (c.world.away_from_place(&self.cfg) == 0 || (self.still >= 2 && near_home)) {
            c.world = World::scatter(&self.cfg, &self.scatter, &mut self.rng);
            self.placed_seen = 0;
            self.still = 0;
        }
        Some(buf.to_vec())
    }
}

/// Serve the simulated camera on `addr` (for example 127.0.0.1:8090),
/// with the operator laying parts as `scatter` says, drawn from `rng`
/// (the table is laid once now).
pub fn serve_camera(
    addr: &str,
    cfg: &CellConfig,
    camera: SimCamera,
    cell: Arc<Mutex<SimCell>>,
    scatter: ScatterOptions,
    mut rng: ChaCha8Rng,
    seed: u64,
) -> Result<CameraServer, StreamError> {
    let listener = TcpListener::bind(addr).map_err(|source| StreamError::Bind {
        addr: addr.to_string(),
        source,
    })?;
    let local = listener.local_addr().map_err(|source| StreamError::Bind {
        addr: addr.to_string(),
        source,
    })?;
    listener
        .set_nonblocking(true)
        .map_err(|source| StreamError::Bind {
            addr: addr.to_string(),
            source,
        })?;
    lock(&cell).world = World::scatter(cfg, &scatter, &mut rng);
    let scene = Arc::new(Mutex::new(Scene {
        cfg: cfg.clone(),
        camera,
        cell,
        scatter,
        rng,
        seed,
        frames: 0,
        placed_seen: 0,
        last_arm: None,
        still: 0,
    }));
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("sim-camera".into())
            .spawn(move || {
                while !stop.load(Ordering::SeqCst) {
                    match listener.accept() {
                        Ok((s, _)) => {
                            let scene = scene.clone();
                            let stop = stop.clone();
                            let _ = std::thread::Builder::new()
                                .name("sim-camera-client".into())
                                .spawn(move || serve_client(s, &scene, &stop));
                        }
                        Err(_) => std::thread::sleep(Duration::from_millis(5)),
                    }
                }
            })
            .map_err(StreamError::Thread)?
    };
    Ok(CameraServer {
        addr: local,
        stop,
        thread: Some(thread),
    })
}

fn serve_client(stream: TcpStream, scene: &Arc<Mutex<Scene>>, stop: &AtomicBool) {
    let _ = stream.set_nonblocking(false);
    let _ = stream.set_read_timeout(Some(Duration::from_secs(5)));
    let mut reader = BufReader::new(match stream.try_clone() {
        Ok(s) => s,
        Err(_) => return,
    });
    let mut out = stream;
    let mut line = String::new();
    if reader.read_line(&mut line).is_err() {
        return;
    }
    let path = line.split_whitespace().nth(1).unwrap_or("").to_string();
    // the rest of the request's head
    loop {
        let mut h = String::new();
        match reader.read_line(&mut h) {
            Ok(0) | Err(_) => break,
            Ok(_) if h.trim().is_empty() => break,
            Ok(_) => {}
        }
    }
    let frame = |operator: bool, ext: &str| {
        scene
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .picture(operator, ext)
    };
    match path.as_str() {
        "/frame.jpg" | "/frame.png" => match frame(true, &path[6..]) {
            Some(jpg) => {
                let kind = if path.ends_with(".png") {
                    "png"
                } else {
                    "jpeg"
                };
                let _ = write!(
                    out,
                    "HTTP/1.0 200 OK\r\nContent-Type: image/{kind}\r\nContent-Length: {}\r\nCache-Control: no-cache\r\n\r\n",
                    jpg.len()
                );
                let _ = out.write_all(&jpg);
            }
            None => {
                let _ = out.write_all(b"HTTP/1.0 500 Internal Server Error\r\n\r\n");
            }
        },
        "/stream.mjpg" => {
            let _ = out.write_all(
                b"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=frame\r\nCache-Control: no-cache\r\n\r\n",
            );
            while !stop.load(Ordering::SeqCst) {
                let Some(jpg) = frame(false, ".jpg") else {
                    break;
                };
                let head = format!(
                    "--frame\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
                    jpg.len()
                );
                if out.write_all(head.as_bytes()).is_err()
                    || out.write_all(&jpg).is_err()
                    || out.write_all(b"\r\n").is_err()
                {
                    break;
                }
                std::thread::sleep(Duration::from_millis(200));
            }
        }
        _ => {
            let _ = out.write_all(
                b"HTTP/1.0 404 Not Found\r\nContent-Type: text/plain\r\n\r\nthe simulated camera serves /frame.jpg, /frame.png and /stream.mjpg\n",
            );
        }
    }
}
