//! The flight recorder: a run written to an MCAP file (the robotics log
//! format Foxglove reads), each message with its wall-clock time.
//!
//! One recorder per process, started by the command (`--record FILE.mcap`)
//! and finished when it ends. The parts of the cell write to it where they
//! already are, without a handle passed through every constructor: the
//! link its protocol lines, the gate its motor commands, the eyes their
//! frames and detections, the estimator's users the pose, the state
//! machine its transitions and the cycle reports. When no recorder runs
//! each call is one atomic load.
//!
//! The recorder never stops the cell: a write that fails is counted and
//! its first error kept, and [`finish`] returns it. Every message is JSON
//! (`message_encoding` `json`, schemas `jsonschema`); camera frames use
//! Foxglove's well-known `foxglove.CompressedImage` (JPEG, base64 in JSON),
//! the rest pickcell's own schemas, named `pickcell.*` (docs/recorder.md).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use base64::Engine;
use serde::Serialize;

/// What is recorded, one channel each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// every camera frame the cell took, JPEG
    Camera,
    /// what the localizer found in a frame
    Detections,
    /// the pose estimate after each move and each correction
    Pose,
    /// every MOVE the motion gate sent, and what the device ran
    MotorCommand,
    /// protocol bytes to the device
    LinkOut,
    /// protocol lines from the device
    LinkIn,
    /// the cell's state machine: each step
    State,
    /// the report of each cycle that ended
    Cycle,
}

impl Topic {
    pub const ALL: [Topic; 8] = [
        Topic::Camera,
        Topic::Detections,
        Topic::Pose,
        Topic::MotorCommand,
        Topic::LinkOut,
        Topic::LinkIn,
        Topic::State,
        Topic::Cycle,
    ];

    /// The channel's topic name.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Camera => "/camera",
            Topic::Detections => "/detections",
            Topic::Pose => "/pose",
            Topic::MotorCommand => "/motor_command",
            Topic::LinkOut => "/link/out",
            Topic::LinkIn => "/link/in",
            Topic::State => "/state",
            Topic::Cycle => "/cycle",
        }
    }

    /// The schema's name.
    pub fn schema(self) -> &'static str {
        match self {
            Topic::Camera => "foxglove.CompressedImage",
            Topic::Detections => "pickcell.Detections",
            Topic::Pose => "pickcell.PoseEstimate",
            Topic::MotorCommand => "pickcell.MotorCommand",
            Topic::LinkOut | Topic::LinkIn => "pickcell.ProtocolLine",
            Topic::State => "pickcell.StateStep",
            Topic::Cycle => "pickcell.CycleReport",
        }
    }

    /// The topic named `name`.
    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The JSON schema of its messages.
    fn json_schema(self) -> serde_json::Value {
        use serde_json::json;
        let time = json!({
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}
        });
        match self {
            Topic::Camera => json!({
                "title": "foxglove.CompressedImage",
                "type": "object",
                "properties": {
                    "timestamp": time,
                    "frame_id": {"type": "string"},
                    "data": {"type": "string", "contentEncoding": "base64"},
                    "format": {"type": "string"}
                }
            }),
            t => json!({
                "title": t.schema(),
                "type": "object",
                "description": "pickcell's own message; docs/recorder.md lists its fields"
            }),
        }
    }
}

/// Why a recording could not be made.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: cannot create the recording: {source}")]
    Create {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {what}: {message}")]
    Mcap {
        path: PathBuf,
        what: &'static str,
        message: String,
    },
    #[error("a recording is already running ({0})")]
    Running(PathBuf),
    #[error("{path}: {failed} messages could not be written; the first: {first}")]
    Lost {
        path: PathBuf,
        failed: u64,
        first: String,
    },
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordSummary {
    pub path: PathBuf,
    /// messages per topic name
    pub messages: BTreeMap<&'static str, u64>,
    pub bytes: u64,
}

struct Recorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: HashMap<Topic, u16>,
    counts: BTreeMap<&'static str, u64>,
    failed: u64,
    first_error: Option<String>,
}

static ACTIVE: AtomicBool = AtomicBool::new(false);
static RECORDER: Mutex<Option<Recorder>> = Mutex::new(None);

/// One message as the tap sees it: a camera frame's JPEG bytes, or any
/// other message's JSON.
#[derive(Debug, Clone, Copy)]
pub enum Tapped<'a> {
    Jpeg {
        frame_id: &'a str,
        data: &'a [u8],
    },
    /// a protocol line's bytes, as they went out or came in
    Line(&'a [u8]),
    Json(&'a [u8]),
}

/// A second listener on everything recorded (the console's hub), called
/// on the thread that records, with or without a file being written.
pub type Tap = Box<dyn Fn(Topic, Tapped<'_>) + Send + Sync>;

static TAPPED: AtomicBool = AtomicBool::new(false);
static TAP: Mutex<Option<std::sync::Arc<Tap>>> = Mutex::new(None);

/// Hand every message from now on to `tap` as well (None: no more).
pub fn set_tap(tap: Option<Tap>) {
    let mut slot = TAP.lock().unwrap_or_else(|p| p.into_inner());
    TAPPED.store(tap.is_some(), Ordering::Release);
    *slot = tap.map(std::sync::Arc::new);
}

fn tap(topic: Topic, msg: Tapped<'_>) {
    if !TAPPED.load(Ordering::Acquire) {
        return;
    }
    // called without the lock held, so that a slow listener never holds
    // up another thread's message
    let t = TAP.lock().unwrap_or_else(|p| p.into_inner()).clone();
    if let Some(t) = t {
        t(topic, msg);
    }
}

fn recording() -> bool {
    ACTIVE.load(Ordering::Acquire)
}

fn lock() -> std::sync::MutexGuard<'static, Option<Recorder>> {
    // a panic elsewhere while holding it leaves a recorder still usable
    RECORDER.lock().unwrap_or_else(|p| p.into_inner())
}

/// Start recording to `path` (created or replaced).
pub fn start(path: &Path) -> Result<(), RecordError> {
    let mut slot = lock();
    if let Some(r) = slot.as_ref() {
        return Err(RecordError::Running(r.path.clone()));
    }
    let file = File::create(path).map_err(|source| RecordError::Create {
        path: path.to_path_buf(),
        source,
    })?;
    let mcap_err = |what: &'static str| {
        move |e: mcap::McapError| RecordError::Mcap {
            path: path.to_path_buf(),
            what,
            message: e.to_string(),
        }
    };
    let mut writer = mcap::WriteOptions::new()
        .profile("")
        .library(concat!("pickcell ", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(file))
        .map_err(mcap_err("writing the header"))?;
    let mut channels = HashMap::new();
    for t in Topic::ALL {
        let schema = serde_json::to_vec(&t.json_schema()).unwrap_or_default();
        let sid = writer
            .add_schema(t.schema(), "jsonschema", &schema)
            .map_err(mcap_err("adding a schema"))?;
        let cid = writer
            .add_channel(sid, t.name(), "json", &BTreeMap::new())
            .map_err(mcap_err("adding a channel"))?;
        channels.insert(t, cid);
    }
    *slot = Some(Recorder {
        path: path.to_path_buf(),
        writer,
        channels,
        counts: BTreeMap::new(),
        failed: 0,
        first_error: None,
    });
    ACTIVE.store(true, Ordering::Release);
    Ok(())
}

/// Whether a recording runs or a tap listens (cheap: callers skip
/// building a message).
pub fn active() -> bool {
    recording() || TAPPED.load(Ordering::Acquire)
}

/// End the recording: the file's summary and index written. `None` when
/// none ran.
pub fn finish() -> Result<Option<RecordSummary>, RecordError> {
    let mut slot = lock();
    ACTIVE.store(false, Ordering::Release);
    let Some(mut r) = slot.take() else {
        return Ok(None);
    };
    r.writer.finish().map_err(|e| RecordError::Mcap {
        path: r.path.clone(),
        what: "finishing",
        message: e.to_string(),
    })?;
    drop(r.writer);
    if let Some(first) = r.first_error {
        return Err(RecordError::Lost {
            path: r.path,
            failed: r.failed,
            first,
        });
    }
    let bytes = std::fs::metadata(&r.path).map(|m| m.len()).unwrap_or(0);
    Ok(Some(RecordSummary {
        path: r.path,
        messages: r.counts,
        bytes,
    }))
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Record `value` on `topic`, now.
pub fn json<T: Serialize + ?Sized>(topic: Topic, value: &T) {
    if !active() {
        return;
    }
    match serde_json::to_vec(value) {
        Ok(data) => {
            if topic != Topic::Camera {
                tap(topic, Tapped::Json(&data));
            }
            if recording() {
                write(topic, &data);
            }
        }
        Err(e) => {
            if let Some(r) = lock().as_mut() {
                r.fail(e.to_string());
            }
        }
    }
}

/// Record a JPEG camera frame (`frame_id`: where it came from).
pub fn jpeg(frame_id: &str, data: &[u8]) {
    if !active() {
        return;
    }
    tap(Topic::Camera, Tapped::Jpeg { frame_id, data });
    if !recording() {
        return;
    }
    let ns = now_ns();
    #[derive(Serialize)]
    struct Time {
        sec: u64,
        nsec: u64,
    }
    #[derive(Serialize)]
    struct CompressedImage<'a> {
        timestamp: Time,
        frame_id: &'a str,
        data: String,
        format: &'static str,
    }
    json(
        Topic::Camera,
        &CompressedImage {
            timestamp: Time {
                sec: ns / 1_000_000_000,
                nsec: ns % 1_000_000_000,
            },
            frame_id,
            data: base64::engine::general_purpose::STANDARD.encode(data),
            format: "jpeg",
        },
    );
}

/// Record a protocol line as bytes went out or came in (escaped to text).
pub fn line(topic: Topic, bytes: &[u8]) {
    if !active() {
        return;
    }
    tap(topic, Tapped::Line(bytes));
    if !recording() {
        return;
    }
    let text: String = bytes
        .iter()
        .flat_map(|&b| std::ascii::escape_default(b))
        .map(char::from)
        .collect();
    match serde_json::to_vec(&serde_json::json!({ "line": text })) {
        Ok(data) => write(topic, &data),
        Err(e) => {
            if let Some(r) = lock().as_mut() {
                r.fail(e.to_string());
            }
        }
    }
}

fn write(topic: Topic, data: &[u8]) {
    let mut slot = lock();
    let Some(r) = slot.as_mut() else { return };
    let Some(&channel_id) = r.channels.get(&topic) else {
        return;
    };
    let count = r.counts.entry(topic.name()).or_insert(0);
    let sequence = *count as u32;
    let ns = now_ns();
    let header = mcap::records::MessageHeader {
        channel_id,
        sequence,
        log_time: ns,
        publish_time: ns,
    };
    match r.writer.write_to_known_channel(&header, data) {
        Ok(()) => *count += 1,
        Err(e) => r.fail(e.to_string()),
    }
}

impl Recorder {
    fn fail(&mut self, e: String) {
        self.failed += 1;
        if self.first_error.is_none() {
            tracing::warn!(path = %self.path.display(), "recording: {e}");
            self.first_error = Some(e);
        }
    }
}
