//! What the console shows, kept in one place: the latest camera frame, the
//! latest message of each kind, the cycle table, and a broadcast of every
//! update to the pages that watch.
//!
//! The hub is fed from two sides. The flight recorder's tap
//! ([`crate::record::set_tap`]) hands it what the cell already records:
//! frames, detections, poses, motor commands, protocol lines, state steps
//! and cycle reports. The controller of `pickcell serve` adds what only it
//! knows: the cycle rows with their scores, the counters, the control
//! phase, the alarms and the calibration in use. Nothing here talks to the
//! device; the hub never blocks the cell for longer than a lock held to
//! copy a message.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use tokio::sync::broadcast;

use crate::record::{Tapped, Topic};

/// The device's state as the protocol lines show it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum DeviceView {
    /// no line seen yet
    Unknown,
    Idle,
    Moving,
    Estop,
    Fault,
}

/// The link's health as counted from the lines in and out.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LinkHealth {
    pub lines_out: u64,
    pub lines_in: u64,
    /// a request sent again with the sequence number of the one before
    pub retransmissions: u64,
    /// `! NAK` events: the device refused a line (CRC, syntax, length)
    pub naks: u64,
    pub moves: u64,
}

/// The latest picture: its running number in the hub, its name, its bytes.
#[derive(Debug, Clone)]
pub struct LatestFrame {
    pub seq: u64,
    pub frame_id: String,
    pub jpeg: Arc<Vec<u8>>,
}

/// Turns what the cell estimates and decides into what the page draws
/// over the picture, in pixels.
pub trait Projector: Send + Sync {
    /// The arm's points for an estimated pose (joints, rad; gripper cm).
    fn arm(&self, joints: &[f64]) -> Option<Value>;
    /// The chosen part (table cm) and the planned grasp point (table cm,
    /// with its height).
    fn target(&self, target_cm: Option<[f64; 2]>, grasp_cm: Option<[f64; 3]>) -> Value;
}

/// What the cell has chosen and planned, as a state step carried it.
type Chosen = (Option<[f64; 2]>, Option<[f64; 3]>);

#[derive(Default)]
struct State {
    frame: Option<LatestFrame>,
    frames: u64,
    /// the last message of each sticky kind (`pose`, `device`, `control`, ...)
    last: BTreeMap<String, Value>,
    rows: Vec<Value>,
    alarms: Vec<Value>,
    device: Option<DeviceView>,
    link: LinkHealth,
    /// the last request out: its `@seq` and verb
    last_out: Option<(String, String)>,
    /// when the device's state and the link's counts were last sent
    device_sent: Option<std::time::Instant>,
    projector: Option<Arc<dyn Projector>>,
    /// the choice the page was last sent
    chosen: Option<Chosen>,
}

/// The console's shared state; cheap to share (`Arc<Hub>`).
pub struct Hub {
    state: Mutex<State>,
    tx: broadcast::Sender<Update>,
}

/// Kinds whose last message a page that connects late is sent at once.
const STICKY: [&str; 10] = [
    "classes",
    "target",
    "pose",
    "detections",
    "device",
    "control",
    "counters",
    "calibration",
    "overlay",
    "state",
];

/// Kinds of which a page needs only the latest: an event stream holds
/// them back and sends what is new of them once a frame period, in one
/// `batch` (a pose comes at every move, the device's state at every line;
/// a page drawing each one costs the cell's computer more than the
/// pictures do).
pub const LATEST_ONLY: [&str; 5] = ["pose", "overlay", "device", "detections", "state"];

/// One update to the pages: its kind, and the message (JSON, with the
/// kind in it).
#[derive(Debug, Clone)]
pub struct Update {
    pub kind: &'static str,
    pub text: Arc<str>,
}

/// The link's counts go to the pages at most this often.
const DEVICE_EVERY: std::time::Duration = std::time::Duration::from_millis(500);

/// The kind of the last message of every stream ([`Hub::close`]).
pub const CLOSED: &str = "closed";

/// Alarms kept for a page that connects late.
const ALARMS_KEPT: usize = 20;

impl Hub {
    pub fn new() -> Arc<Hub> {
        let (tx, _) = broadcast::channel(1024);
        Arc::new(Hub {
            state: Mutex::new(State::default()),
            tx,
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Watch every update from now on (JSON text, one object each, with
    /// its `kind`).
    pub fn subscribe(&self) -> broadcast::Receiver<Update> {
        self.tx.subscribe()
    }

    /// Send `value` (an object) as kind `kind` to every page; the sticky
    /// kinds are kept for pages that connect later, rows and alarms in
    /// their lists.
    pub fn publish(&self, kind: &'static str, mut value: Value) {
        if let Value::Object(m) = &mut value {
            m.insert("kind".into(), Value::String(kind.into()));
        }
        {
            let mut s = self.lock();
            match kind {
                "row" => s.rows.push(value.clone()),
                "alarm" => {
                    s.alarms.push(value.clone());
                    let n = s.alarms.len();
                    if n > ALARMS_KEPT {
                        s.alarms.drain(..n - ALARMS_KEPT);
                    }
                }
                k if STICKY.contains(&k) => {
                    s.last.insert(k.to_string(), value.clone());
                }
                _ => {}
            }
        }
        // no page watching is not an error
        let _ = self.tx.send(Update {
            kind,
            text: Arc::from(value.to_string()),
        });
    }

    /// The console ends: every page's event stream is closed after this
    /// last message.
    pub fn close(&self) {
        self.publish(CLOSED, json!({}));
    }

    /// An alarm in plain words, with what to do about it.
    pub fn alarm(&self, level: &str, text: &str, fix: &str) {
        self.publish("alarm", json!({"level": level, "text": text, "fix": fix}));
    }

    /// Everything a page that connects now needs, as one `snapshot`.
    pub fn snapshot(&self) -> String {
        let s = self.lock();
        let mut m = serde_json::Map::new();
        m.insert("kind".into(), json!("snapshot"));
        for (k, v) in &s.last {
            m.insert(k.clone(), v.clone());
        }
        m.insert("rows".into(), Value::Array(s.rows.clone()));
        m.insert("alarms".into(), Value::Array(s.alarms.clone()));
        m.insert(
            "frame".into(),
            s.frame.as_ref().map_or(
                Value::Null,
                |f| json!({"seq": f.seq, "frame_id": f.frame_id}),
            ),
        );
        Value::Object(m).to_string()
    }

    /// A new camera picture (JPEG). Pages hear of it through the server's
    /// frame ticker, at most a few a second.
    pub fn frame(&self, frame_id: &str, jpeg: Vec<u8>) {
        let mut s = self.lock();
        s.frames += 1;
        let seq = s.frames;
        s.frame = Some(LatestFrame {
            seq,
            frame_id: frame_id.to_string(),
            jpeg: Arc::new(jpeg),
        });
    }

    /// The latest picture, if any.
    pub fn latest_frame(&self) -> Option<LatestFrame> {
        self.lock().frame.clone()
    }

    /// What draws the estimated arm, the chosen part and its grasp over the
    /// picture.
    pub fn set_projector(&self, p: impl Projector + 'static) {
        self.lock().projector = Some(Arc::new(p));
    }

    /// The device's state as the lines have shown it.
    pub fn device(&self) -> Option<DeviceView> {
        self.lock().device
    }

    /// The link's health so far.
    pub fn link(&self) -> LinkHealth {
        self.lock().link
    }

    /// One message the flight recorder's tap hands on.
    pub fn on_record(&self, topic: Topic, msg: Tapped<'_>) {
        match (topic, msg) {
            (Topic::Camera, Tapped::Jpeg { frame_id, data }) => self.frame(frame_id, data.to_vec()),
            (Topic::LinkOut | Topic::LinkIn, Tapped::Line(bytes)) => {
                self.on_line(topic, &String::from_utf8_lossy(bytes))
            }
            (_, Tapped::Json(data)) => {
                let Ok(v) = serde_json::from_slice::<Value>(data) else {
                    return;
                };
                match topic {
                    Topic::Detections => self.publish("detections", v),
                    Topic::Pose => self.on_pose(v),
                    Topic::State => self.on_state(v),
                    _ => {}
                }
            }
            _ => {}
        }
    }

    fn on_pose(&self, v: Value) {
        let joints: Option<Vec<f64>> = v
            .get("joints")
            .and_then(|j| Vec::<f64>::deserialize(j).ok());
        let projector = self.lock().projector.clone();
        if let (Some(j), Some(p)) = (joints.as_deref(), projector)
            && let Some(o) = p.arm(j)
        {
            self.publish("overlay", o);
        }
        self.publish("pose", v);
    }

    /// A step of the cell's state machine; the part it chose and the grasp
    /// it planned drawn as soon as a step carries them, and gone when one
    /// no longer does (a new cycle).
    fn on_state(&self, v: Value) {
        fn get<T: serde::de::DeserializeOwned>(v: &Value, k: &str) -> Option<T> {
            v.get(k).and_then(|x| T::deserialize(x).ok())
        }
        let chosen: Chosen = (get(&v, "target_cm"), get(&v, "grasp_point_cm"));
        let projector = {
            let mut s = self.lock();
            if s.chosen == Some(chosen) {
                None
            } else {
                s.chosen = Some(chosen);
                s.projector.clone()
            }
        };
        if let Some(p) = projector {
            self.publish("target", p.target(chosen.0, chosen.1));
        }
        self.publish("state", v);
    }

    /// A protocol line: counted, and the device's state followed
    /// (PROTOCOL.md: `@seq VERB ...` out; `@seq OK|ERR ...` and `! EVENT`
    /// in).
    fn on_line(&self, topic: Topic, line: &str) {
        let (send, now) = {
            let mut s = self.lock();
            let was = (s.device, s.link);
            s.follow(topic, line);
            let now = (s.device, s.link);
            // a change of state or a fault of the line at once, the counts
            // at most twice a second
            let send = now.0 != was.0
                || now.1.naks != was.1.naks
                || now.1.retransmissions != was.1.retransmissions
                || s.device_sent.is_none_or(|t| t.elapsed() >= DEVICE_EVERY);
            if send {
                s.device_sent = Some(std::time::Instant::now());
            }
            (send, now)
        };
        if send {
            self.publish(
                "device",
                json!({"state": now.0.unwrap_or(DeviceView::Unknown), "link": now.1}),
            );
        }
    }
}

impl State {
    /// Count `line` and follow the device's state through it.
    fn follow(&mut self, topic: Topic, line: &str) {
        let body = line.split('*').next().unwrap_or("");
        let mut words = body.split_whitespace();
        let first = words.next().unwrap_or("");
        let second = words.next().unwrap_or("");
        if topic == Topic::LinkOut {
            self.link.lines_out += 1;
            if !first.starts_with('@') {
                return;
            }
            if self.last_out.as_ref().is_some_and(|(seq, _)| seq == first) {
                self.link.retransmissions += 1;
            } else if second == "MOVE" {
                self.link.moves += 1;
            }
            self.last_out = Some((first.to_string(), second.to_string()));
            return;
        }
        self.link.lines_in += 1;
        let latched = matches!(self.device, Some(DeviceView::Estop | DeviceView::Fault));
        let verb = self.last_out.as_ref().map(|(_, v)| v.as_str());
        self.device = match (first, second) {
            ("!", "NAK") => {
                self.link.naks += 1;
                self.device
            }
            ("!", "ESTOP") => Some(DeviceView::Estop),
            ("!", "FAULT") => Some(DeviceView::Fault),
            ("!", "BOOT") => Some(DeviceView::Idle),
            ("!", "DONE") if !latched => Some(DeviceView::Idle),
            (seq, "OK") if seq.starts_with('@') => match words.next() {
                Some("IDLE") => Some(DeviceView::Idle),
                Some("MOVING") => Some(DeviceView::Moving),
                Some("ESTOP") => Some(DeviceView::Estop),
                Some("FAULT") => Some(DeviceView::Fault),
                _ => match verb {
                    Some("MOVE") => Some(DeviceView::Moving),
                    Some("RESET") => Some(DeviceView::Idle),
                    _ => self.device.or(Some(DeviceView::Idle)),
                },
            },
            (seq, "ERR") if seq.starts_with('@') => match words.nth(1) {
                Some("ESTOP") => Some(DeviceView::Estop),
                Some("FAULT") => Some(DeviceView::Fault),
                _ => self.device,
            },
            _ => self.device,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(hub: &Hub, topic: Topic, text: &str) {
        hub.on_record(topic, Tapped::Line(text.as_bytes()));
    }

    #[test]
    fn the_device_state_and_the_link_health_follow_the_lines() {
        let hub = Hub::new();
        assert_eq!(hub.device(), None);
        line(&hub, Topic::LinkOut, "@7 MOVE 100 0 0 0 0*45B9\n");
        line(&hub, Topic::LinkIn, "@7 OK*1234\n");
        assert_eq!(hub.device(), Some(DeviceView::Moving));
        // the same seq again is a retransmission, not a second move
        line(&hub, Topic::LinkOut, "@7 MOVE 100 0 0 0 0*45B9\n");
        line(&hub, Topic::LinkIn, "! NAK 1 CRC*ABCD\n");
        line(&hub, Topic::LinkIn, "! DONE 7 100 0 0 0 0 OK*ABCD\n");
        assert_eq!(hub.device(), Some(DeviceView::Idle));
        line(&hub, Topic::LinkIn, "! ESTOP*ABCD\n");
        assert_eq!(hub.device(), Some(DeviceView::Estop));
        // a DONE after the e-stop leaves it latched
        line(&hub, Topic::LinkIn, "! DONE 7 50 0 0 0 0 ESTOP*ABCD\n");
        assert_eq!(hub.device(), Some(DeviceView::Estop));
        line(&hub, Topic::LinkOut, "@8 RESET*0000\n");
        line(&hub, Topic::LinkIn, "@8 OK*0000\n");
        assert_eq!(hub.device(), Some(DeviceView::Idle));
        line(&hub, Topic::LinkOut, "@9 STATUS*0000\n");
        line(&hub, Topic::LinkIn, "@9 OK FAULT 0 0 0 0 0*0000\n");
        assert_eq!(hub.device(), Some(DeviceView::Fault));
        let l = hub.link();
        assert_eq!(
            (l.moves, l.retransmissions, l.naks, l.lines_out, l.lines_in),
            (1, 1, 1, 4, 7)
        );
    }

    #[test]
    fn a_late_page_gets_the_last_of_each_kind_and_every_row() {
        let hub = Hub::new();
        let mut rx = hub.subscribe();
        hub.publish("control", json!({"phase": "idle"}));
        hub.publish("control", json!({"phase": "running"}));
        hub.publish("row", json!({"cycle": 1}));
        hub.publish("row", json!({"cycle": 2}));
        hub.publish("alarm", json!({"text": "a", "fix": "b"}));
        hub.frame("sim#0", vec![0xFF, 0xD8]);
        let snap: Value = serde_json::from_str(&hub.snapshot()).unwrap();
        assert_eq!(snap["control"]["phase"], "running");
        assert_eq!(snap["rows"].as_array().unwrap().len(), 2);
        assert_eq!(snap["alarms"].as_array().unwrap().len(), 1);
        assert!(snap.get("alarm").is_none(), "alarms are a list, not sticky");
        assert_eq!(snap["frame"]["frame_id"], "sim#0");
        assert_eq!(hub.latest_frame().unwrap().jpeg.as_slice(), &[0xFF, 0xD8]);
        // every update went out, each with its kind
        let first = rx.try_recv().unwrap();
        assert_eq!(first.kind, "control");
        let first: Value = serde_json::from_str(&first.text).unwrap();
        assert_eq!(first["kind"], "control");
        assert_eq!(first["phase"], "idle");
    }

    /// Draws a pose as its first two joints and a point as its x and y.
    struct Flat;

    impl Projector for Flat {
        fn arm(&self, j: &[f64]) -> Option<Value> {
            Some(json!({"arm_px": [[j[0], j[1]]]}))
        }
        fn target(&self, t: Option<[f64; 2]>, g: Option<[f64; 3]>) -> Value {
            json!({"target_px": t, "grasp_px": g.map(|g| [g[0], g[1]])})
        }
    }

    #[test]
    fn a_pose_is_drawn_by_the_projector() {
        let hub = Hub::new();
        hub.set_projector(Flat);
        let pose = json!({"why": "move", "joints": [1.0, 2.0, 3.0, 4.0, 5.0]}).to_string();
        hub.on_record(Topic::Pose, Tapped::Json(pose.as_bytes()));
        let snap: Value = serde_json::from_str(&hub.snapshot()).unwrap();
        assert_eq!(snap["overlay"]["arm_px"], json!([[1.0, 2.0]]));
        assert_eq!(snap["pose"]["why"], "move");
    }

    #[test]
    fn the_chosen_part_is_drawn_at_the_step_that_chose_it_and_gone_at_the_next_cycle() {
        let hub = Hub::new();
        hub.set_projector(Flat);
        let mut rx = hub.subscribe();
        let step = |v: Value| {
            let text = v.to_string();
            hub.on_record(Topic::State, Tapped::Json(text.as_bytes()));
        };
        let targets = |rx: &mut broadcast::Receiver<Update>| {
            let mut out = Vec::new();
            while let Ok(u) = rx.try_recv() {
                if u.kind == "target" {
                    out.push(serde_json::from_str::<Value>(&u.text).unwrap());
                }
            }
            out
        };
        step(json!({"event": "StartCycle", "to": "Capturing"}));
        assert_eq!(targets(&mut rx)[0]["target_px"], Value::Null);
        step(json!({"event": "Chosen", "to": "Planning", "target_cm": [3.0, 20.0]}));
        let t = targets(&mut rx);
        assert_eq!(t.len(), 1, "{t:?}");
        assert_eq!(t[0]["target_px"], json!([3.0, 20.0]));
        assert_eq!(t[0]["grasp_px"], Value::Null);
        // the same choice again: not sent again
        step(json!({"event": "Planned", "target_cm": [3.0, 20.0]}));
        assert!(targets(&mut rx).is_empty());
        step(
            json!({"event": "Planned", "target_cm": [3.0, 20.0], "grasp_point_cm": [3.1, 20.2, 1.5]}),
        );
        assert_eq!(targets(&mut rx)[0]["grasp_px"], json!([3.1, 20.2]));
        step(json!({"event": "StartCycle", "to": "Capturing"}));
        let t = targets(&mut rx);
        assert_eq!(
            t[0]["target_px"],
            Value::Null,
            "a new cycle has chosen nothing yet"
        );
        let snap: Value = serde_json::from_str(&hub.snapshot()).unwrap();
        assert_eq!(snap["target"]["target_px"], Value::Null);
        assert_eq!(snap["state"]["event"], "StartCycle");
    }
}
