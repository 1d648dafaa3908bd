//! Frame sources for real pictures: a camera through OpenCV's `VideoCapture`,
//! and image files (one path, a glob, or a directory, in sorted order). The
//! simulated camera lives in `sim::camera` and implements the same trait.

use std::path::{Path, PathBuf};
use std::time::Instant;

use opencv::core::{Mat, MatTraitConst};
use opencv::imgcodecs;
use opencv::prelude::*;
use opencv::videoio;

use super::picture::check_picture;
use super::{Frame, FrameSource, VisionError};

/// Image file extensions read by [`ImageFiles`] from a directory.
pub const IMAGE_EXTENSIONS: [&str; 7] = ["png", "jpg", "jpeg", "bmp", "tif", "tiff", "ppm"];

/// Read one image file as BGR `CV_8UC3` (grey images are converted).
/// Pictures over the size limit are refused from their header, before
/// decoding ([`check_picture`]).
pub fn read_bgr(path: &Path) -> Result<Mat, VisionError> {
    let name = path.to_string_lossy();
    check_picture(path)?;
    let m = imgcodecs::imread(&name, imgcodecs::IMREAD_COLOR).map_err(|e| VisionError::Image {
        path: path.to_path_buf(),
        reason: e.message,
    })?;
    if m.empty() {
        return Err(VisionError::Image {
            path: path.to_path_buf(),
            reason: "not an image OpenCV can decode".into(),
        });
    }
    Ok(m)
}

/// Read one image file as 8-bit RGB with the `image` crate, after the same
/// size guard as [`read_bgr`].
pub fn read_rgb(path: &Path) -> Result<image::RgbImage, VisionError> {
    check_picture(path)?;
    Ok(image::open(path)
        .map_err(|e| VisionError::Image {
            path: path.to_path_buf(),
            reason: image_reason(&e),
        })?
        .to_rgb8())
}

/// An `image` error as one line (the OS reason of an I/O error, not its Debug form).
pub fn image_reason(e: &image::ImageError) -> String {
    match e {
        image::ImageError::IoError(io) => io.to_string(),
        other => other.to_string(),
    }
}

/// Write an image (format from the extension).
pub fn write_image(path: &Path, image: &Mat) -> Result<(), VisionError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| VisionError::Image {
            path: path.to_path_buf(),
            reason: format!("cannot create folder: {e}"),
        })?;
    }
    let ok = imgcodecs::imwrite(&path.to_string_lossy(), image, &opencv::core::Vector::new())
        .map_err(|e| VisionError::Image {
            path: path.to_path_buf(),
            reason: e.message,
        })?;
    if !ok {
        return Err(VisionError::Image {
            path: path.to_path_buf(),
            reason: "OpenCV could not write it (unknown extension?)".into(),
        });
    }
    Ok(())
}

/// Expand a path, a glob or a directory into a sorted list of image files.
/// A pattern that names nothing is [`VisionError::NoImages`].
pub fn expand_images(pattern: &str) -> Result<Vec<PathBuf>, VisionError> {
    let p = Path::new(pattern);
    let mut out: Vec<PathBuf> = if p.is_dir() {
        let rd = std::fs::read_dir(p).map_err(|e| VisionError::Image {
            path: p.to_path_buf(),
            reason: format!("cannot list folder: {e}"),
        })?;
        rd.filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|f| {
                f.is_file()
                    && f.extension().and_then(|x| x.to_str()).is_some_and(|x| {
                        IMAGE_EXTENSIONS.contains(&x.to_ascii_lowercase().as_str())
                    })
            })
            .collect()
    } else if p.is_file() {
        vec![p.to_path_buf()]
    } else {
        let paths = glob::glob(pattern).map_err(|e| VisionError::Setting {
            key: "images".into(),
            reason: format!("bad glob `{pattern}`: {e}"),
        })?;
        paths
            .filter_map(|r| r.ok())
            .filter(|f| f.is_file())
            .collect()
    };
    out.sort();
    if out.is_empty() {
        return Err(VisionError::NoImages {
            pattern: pattern.to_string(),
        });
    }
    Ok(out)
}

/// Frames from image files, in order.
#[derive(Debug)]
pub struct ImageFiles {
    files: Vec<PathBuf>,
    next: usize,
}

impl ImageFiles {
    /// From one path, a glob or a directory.
    pub fn open(pattern: &str) -> Result<ImageFiles, VisionError> {
        Ok(ImageFiles {
            files: expand_images(pattern)?,
            next: 0,
        })
    }

    /// From an explicit list of files.
    pub fn from_files(files: Vec<PathBuf>) -> ImageFiles {
        ImageFiles { files, next: 0 }
    }

    /// The files, in the order they are delivered.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }
}

impl FrameSource for ImageFiles {
    fn next_frame(&mut self) -> Result<Option<Frame>, VisionError> {
        let Some(path) = self.files.get(self.next).cloned() else {
            return Ok(None);
        };
        let index = self.next as u64;
        self.next += 1;
        let m = read_bgr(&path)?;
        Frame::new(m, index, 0.0, path.display().to_string()).map(Some)
    }
}

/// Which camera to open.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraDevice {
    /// a device index (`/dev/video0` is 0)
    Index(u32),
    /// a device path or a stream URL
    Path(PathBuf),
}

impl std::fmt::Display for CameraDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CameraDevice::Index(i) => write!(f, "{i}"),
            CameraDevice::Path(p) => write!(f, "{}", p.display()),
        }
    }
}

/// A real camera through OpenCV's `VideoCapture` (V4L2 on Linux).
pub struct Camera {
    cap: videoio::VideoCapture,
    device: CameraDevice,
    started: Instant,
    index: u64,
}

impl std::fmt::Debug for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Camera")
            .field("device", &self.device)
            .field("index", &self.index)
            .finish()
    }
}

impl Camera {
    /// Open a camera and ask for a resolution. A missing or busy camera is
    /// one [`VisionError::Camera`] naming the device.
    pub fn open(
        device: CameraDevice,
        width_px: u32,
        height_px: u32,
    ) -> Result<Camera, VisionError> {
        let err = |reason: String| VisionError::Camera {
            device: device.to_string(),
            reason,
        };
        let cap = match &device {
            CameraDevice::Index(i) => videoio::VideoCapture::new(*i as i32, videoio::CAP_ANY),
            CameraDevice::Path(p) => {
                videoio::VideoCapture::from_file(&p.to_string_lossy(), videoio::CAP_ANY)
            }
        }
        .map_err(|e| err(e.message))?;
        let mut cap = cap;
        if !cap.is_opened().map_err(|e| err(e.message))? {
            return Err(err(
                "cannot open it (missing, busy in another program, or no permission)".into(),
            ));
        }
        // Resolution requests may be ignored by the driver; the frames tell.
        let _ = cap.set(videoio::CAP_PROP_FRAME_WIDTH, width_px as f64);
        let _ = cap.set(videoio::CAP_PROP_FRAME_HEIGHT, height_px as f64);
        Ok(Camera {
            cap,
            device,
            started: Instant::now(),
            index: 0,
        })
    }
}

impl FrameSource for Camera {
    fn next_frame(&mut self) -> Result<Option<Frame>, VisionError> {
        let mut m = Mat::default();
        let ok = self.cap.read(&mut m).map_err(|e| VisionError::Camera {
            device: self.device.to_string(),
            reason: e.message,
        })?;
        if !ok || m.empty() {
            return Err(VisionError::Camera {
                device: self.device.to_string(),
                reason: "delivered no frame (unplugged or busy?)".into(),
            });
        }
        let ts = self.started.elapsed().as_secs_f64() * 1000.0;
        let idx = self.index;
        self.index += 1;
        Frame::new(m, idx, ts, format!("camera:{}", self.device)).map(Some)
    }
}

/// Open the camera named by the config's `[camera]` (`source` = an index or a
/// device path, resolution `width_px` x `height_px`). The simulated camera
/// (`source = "sim"`) needs a world and lives in `sim::camera::SimFrames`.
pub fn open_configured_camera(cfg: &crate::config::CameraConfig) -> Result<Camera, VisionError> {
    use crate::config::CameraSource;
    let device = match &cfg.source {
        CameraSource::Index(i) => CameraDevice::Index(*i),
        CameraSource::Path(p) => CameraDevice::Path(p.clone()),
        CameraSource::Sim => {
            return Err(VisionError::Setting {
                key: "camera.source".into(),
                reason: "is `sim`: the simulated camera is built from the simulated world (sim::camera::SimFrames), not opened".into(),
            });
        }
    };
    Camera::open(device, cfg.width_px, cfg.height_px)
}

/// A camera as an operator names it on the command line (`--camera`): a
/// device index (`0` is `/dev/video0`), a `/dev/video*` path, a network
/// camera's snapshot URL (`http://HOST:PORT/frame.jpg`: one request per
/// picture, and one taken now, so that a camera that is not there is found
/// before anything moves), another URL (a video stream), or pictures (a
/// file, glob or folder). Frames of `width` x `height` are asked of a device.
pub fn open_camera_spec(
    spec: &str,
    width: u32,
    height: u32,
) -> Result<Box<dyn FrameSource>, VisionError> {
    let snapshot =
        spec.starts_with("http://") && [".jpg", ".jpeg", ".png"].iter().any(|e| spec.ends_with(e));
    Ok(
        if !spec.is_empty() && spec.bytes().all(|b| b.is_ascii_digit()) {
            let index = spec.parse().map_err(|_| VisionError::Camera {
                device: spec.to_string(),
                reason: "not a device index".into(),
            })?;
            Box::new(Camera::open(CameraDevice::Index(index), width, height)?)
        } else if snapshot {
            let mut cam = HttpSnapshot::new(spec)?;
            cam.next_frame()?;
            Box::new(cam)
        } else if spec.starts_with("/dev/") || spec.contains("://") {
            Box::new(Camera::open(
                CameraDevice::Path(PathBuf::from(spec)),
                width,
                height,
            )?)
        } else {
            Box::new(ImageFiles::open(spec)?)
        },
    )
}

/// A network camera's snapshot URL (`http://HOST:PORT/PATH`, for example
/// `http://127.0.0.1:8090/frame.jpg`): each frame is one HTTP request, so
/// every picture shows the scene at the moment it is asked for (a video
/// stream's buffer would hand out frames from before the last move).
pub struct HttpSnapshot {
    url: String,
    host: String,
    addr: String,
    path: String,
    index: u64,
    t0: Instant,
}

/// Seconds a snapshot may take (to connect, or to answer) before the
/// camera counts as gone.
pub const SNAPSHOT_TIMEOUT_S: u64 = 10;

impl HttpSnapshot {
    /// Parse the URL (nothing is connected until the first frame).
    pub fn new(url: &str) -> Result<HttpSnapshot, VisionError> {
        let err = |reason: &str| VisionError::Camera {
            device: url.to_string(),
            reason: reason.to_string(),
        };
        let rest = url
            .strip_prefix("http://")
            .ok_or_else(|| err("a snapshot URL starts with http://"))?;
        let (host_port, path) = match rest.find('/') {
            Some(i) => (&rest[..i], &rest[i..]),
            None => (rest, "/"),
        };
        if host_port.is_empty() {
            return Err(err("no host in the URL"));
        }
        let addr = if host_port.contains(':') {
            host_port.to_string()
        } else {
            format!("{host_port}:80")
        };
        let host = host_port.split(':').next().unwrap_or(host_port).to_string();
        Ok(HttpSnapshot {
            url: url.to_string(),
            host,
            addr,
            path: path.to_string(),
            index: 0,
            t0: Instant::now(),
        })
    }

    fn fetch(&self) -> Result<Vec<u8>, String> {
        use std::io::{Read, Write};
        use std::net::ToSocketAddrs;
        let timeout = std::time::Duration::from_secs(SNAPSHOT_TIMEOUT_S);
        let sock = self
            .addr
            .to_socket_addrs()
            .map_err(|e| format!("cannot resolve {}: {e}", self.addr))?
            .next()
            .ok_or_else(|| format!("cannot resolve {}", self.addr))?;
        let mut s = std::net::TcpStream::connect_timeout(&sock, timeout)
            .map_err(|e| format!("cannot connect: {e}"))?;
        s.set_read_timeout(Some(timeout))
            .map_err(|e| e.to_string())?;
        s.set_write_timeout(Some(timeout))
            .map_err(|e| e.to_string())?;
        write!(
            s,
            "GET {} HTTP/1.0\r\nHost: {}\r\nConnection: close\r\n\r\n",
            self.path, self.host
        )
        .map_err(|e| format!("cannot send the request: {e}"))?;
        let mut all = Vec::new();
        s.take(64 << 20)
            .read_to_end(&mut all)
            .map_err(|e| format!("reading the answer: {e}"))?;
        let head_end = all
            .windows(4)
            .position(|w| w == b"\r\n\r\n")
            .ok_or("the answer has no HTTP header")?;
        let head = String::from_utf8_lossy(&all[..head_end]);
        let status = head.lines().next().unwrap_or("");
        if status.split_whitespace().nth(1) != Some("200") {
            return Err(format!("the camera answered `{status}`"));
        }
        Ok(all[head_end + 4..].to_vec())
    }
}

impl FrameSource for HttpSnapshot {
    fn next_frame(&mut self) -> Result<Option<Frame>, VisionError> {
        let err = |reason: String| VisionError::Camera {
            device: self.url.clone(),
            reason,
        };
        let body = self.fetch().map_err(err)?;
        let buf = opencv::core::Vector::<u8>::from_slice(&body);
        let m = imgcodecs::imdecode(&buf, imgcodecs::IMREAD_COLOR)
            .map_err(|e| err(format!("not a picture: {}", e.message)))?;
        if m.empty() {
            return Err(err("the answer is not a picture".into()));
        }
        let i = self.index;
        self.index += 1;
        Frame::new(
            m,
            i,
            self.t0.elapsed().as_secs_f64() * 1000.0,
            self.url.clone(),
        )
        .map(Some)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_spec_opens_pictures_and_refuses_what_is_not_there() {
        let dir = std::env::temp_dir().join(format!("pickcell-spec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let pic = dir.join("table.png");
        let m = Mat::new_rows_cols_with_default(
            24,
            32,
            opencv::core::CV_8UC3,
            opencv::core::Scalar::all(90.0),
        )
        .unwrap();
        write_image(&pic, &m).unwrap();
        // a picture file: its frame comes back, then the source runs out
        let mut src = open_camera_spec(&pic.to_string_lossy(), 640, 480).unwrap();
        let f = src.next_frame().unwrap().expect("one frame");
        assert_eq!((f.width_px(), f.height_px()), (32, 24));
        assert!(src.next_frame().unwrap().is_none());
        // a folder of pictures works the same way
        assert!(open_camera_spec(&dir.to_string_lossy(), 640, 480).is_ok());
        // no such pictures, and a snapshot camera nobody serves: errors now
        assert!(open_camera_spec(&dir.join("none-*.png").to_string_lossy(), 640, 480).is_err());
        assert!(open_camera_spec("http://127.0.0.1:1/frame.jpg", 640, 480).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
