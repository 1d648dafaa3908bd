//! The console's web server: one self-contained page, server-sent events,
//! the latest camera frame as JPEG, and the control requests.
//!
//! It runs on its own thread with its own small async runtime, so the cell
//! never waits on a page: closing every page changes nothing in the cell.
//! Control requests carry the token (`X-Pickcell-Token`) when one is set,
//! and all but the e-stop come from the one page that holds control
//! (`X-Pickcell-Client`, claimed with `POST /api/claim`, held while that
//! page's event stream stays open). The e-stop is sent by the server at
//! once, on its own handle of the port, before the controller hears of it.

use std::collections::HashMap;
use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use axum::Router;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use serde_json::{Value, json};

use super::hub::{Hub, LATEST_ONLY, Update};

/// The page, with its script and style inline (no CDN: a cell may have no
/// internet).
const PAGE: &str = include_str!("page.html");

/// How long the server waits for open connections once told to end.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

/// What an operator asks of the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// run cycles (again)
    Start,
    /// finish the cycle that runs, then wait
    Pause,
    /// motors off now; the cycle that runs ends
    Stop,
    /// the e-stop byte went out (the server sent it)
    EStop,
    /// the operator has cleared the cause, put the arm at home by hand and
    /// confirms it
    Clear,
    /// take only these classes (empty: all)
    Classes(Vec<String>),
    /// pick the part nearest this picture point next (px)
    PickAt([f64; 2]),
}

/// Sends the e-stop byte on the console's own handle of the port.
pub type EstopFn = Arc<dyn Fn() -> Result<(), String> + Send + Sync>;

/// Extra status only the dry run has (the twin's device), for tests.
pub type SimStatusFn = Arc<dyn Fn() -> Value + Send + Sync>;

/// Who may do what.
#[derive(Debug, Clone, Default)]
pub struct Access {
    /// every control request must carry it (None: no token asked, only
    /// allowed on the loopback address)
    pub token: Option<String>,
    /// no control at all: the page only watches
    pub view_only: bool,
}

/// Why the console could not start.
#[derive(Debug, thiserror::Error)]
pub enum ConsoleError {
    #[error("--bind {addr}: cannot listen there")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("console: cannot start its thread: {0}")]
    Thread(std::io::Error),
}

/// What the server needs.
pub struct ServerParts {
    pub hub: Arc<Hub>,
    pub commands: Sender<Command>,
    pub estop: EstopFn,
    pub access: Access,
    /// frames a second sent to each page, at most
    pub fps: f64,
    pub sim_status: Option<SimStatusFn>,
    /// the link's interrupt: Stop sets it at once (the running move is
    /// stopped, no new one starts), Start clears it
    pub interrupt: Arc<std::sync::atomic::AtomicBool>,
}

struct App {
    parts: ServerParts,
    controller: Mutex<Option<String>>,
    /// open event streams per page
    streams: Mutex<HashMap<String, usize>>,
    /// what the pages were sent, for the session's last line
    served: Arc<ServedCounts>,
}

/// What the console sent its pages over a session.
#[derive(Debug, Default)]
struct ServedCounts {
    streams: AtomicU64,
    frames: AtomicU64,
}

/// What the console sent its pages, counted when it stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Served {
    /// event streams opened (a page opens one, and one more each time it
    /// reconnects)
    pub streams: u64,
    /// live pictures sent
    pub frames: u64,
}

/// The server, running; dropped or [`Running::stop`]ped, it ends.
pub struct Running {
    pub addr: SocketAddr,
    hub: Arc<Hub>,
    served: Arc<ServedCounts>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Running {
    /// End the server, wait for its thread, and say what the pages were
    /// sent.
    pub fn stop(mut self) -> Served {
        self.end();
        Served {
            streams: self.served.streams.load(Ordering::Relaxed),
            frames: self.served.frames.load(Ordering::Relaxed),
        }
    }
    fn end(&mut self) {
        // the pages' event streams end first, or the server would wait
        // for them
        self.hub.close();
        if let Some(s) = self.shutdown.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.end();
    }
}

/// Listen on `addr` and serve the console on a thread of its own.
pub fn start(addr: SocketAddr, parts: ServerParts) -> Result<Running, ConsoleError> {
    let listener =
        std::net::TcpListener::bind(addr).map_err(|source| ConsoleError::Bind { addr, source })?;
    let local = listener
        .local_addr()
        .map_err(|source| ConsoleError::Bind { addr, source })?;
    listener
        .set_nonblocking(true)
        .map_err(|source| ConsoleError::Bind { addr, source })?;
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let hub = parts.hub.clone();
    let served = Arc::new(ServedCounts::default());
    let app = Arc::new(App {
        parts,
        controller: Mutex::new(None),
        streams: Mutex::new(HashMap::new()),
        served: served.clone(),
    });
    let thread = std::thread::Builder::new()
        .name("console".into())
        .spawn(move || {
            let rt = match tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
            {
                Ok(rt) => rt,
                Err(e) => {
                    tracing::error!("console: no async runtime: {e}");
                    return;
                }
            };
            rt.block_on(async move {
                let listener = match tokio::net::TcpListener::from_std(listener) {
                    Ok(l) => l,
                    Err(e) => {
                        tracing::error!("console: {local}: {e}");
                        return;
                    }
                };
                let router = router(app);
                let (ended_tx, ended_rx) = tokio::sync::oneshot::channel::<()>();
                let served = axum::serve(listener, router).with_graceful_shutdown(async move {
                    let _ = rx.await;
                    let _ = ended_tx.send(());
                });
                // after the signal, connections get a moment to finish,
                // then the server ends regardless
                let grace = async move {
                    let _ = ended_rx.await;
                    tokio::time::sleep(SHUTDOWN_GRACE).await;
                };
                tokio::select! {
                    r = served => if let Err(e) = r {
                        tracing::error!("console: {local}: {e}");
                    },
                    _ = grace => tracing::warn!("console: {local}: a page did not let go; ended anyway"),
                }
            });
        })
        .map_err(ConsoleError::Thread)?;
    Ok(Running {
        addr: local,
        hub,
        served,
        shutdown: Some(tx),
        thread: Some(thread),
    })
}

fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/api/events", get(events))
        .route("/api/frame.jpg", get(frame))
        .route("/api/status", get(status))
        .route("/api/sim", get(sim))
        .route("/api/claim", post(claim))
        .route("/api/control/{action}", post(control))
        .with_state(app)
}

async fn page() -> Html<&'static str> {
    Html(PAGE)
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// Releases control when the controlling page's event stream ends.
struct Watcher {
    app: Arc<App>,
    client: Option<String>,
}

impl Drop for Watcher {
    fn drop(&mut self) {
        let Some(client) = &self.client else { return };
        let left = {
            let mut streams = self.app.streams.lock().unwrap_or_else(|p| p.into_inner());
            let n = streams.entry(client.clone()).or_insert(1);
            *n = n.saturating_sub(1);
            let left = *n;
            if left == 0 {
                streams.remove(client);
            }
            left
        };
        let mut c = self
            .app
            .controller
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        if left == 0 && c.as_deref() == Some(client.as_str()) {
            tracing::info!("console: the controlling page left; control is free");
            *c = None;
        }
    }
}

struct Stream {
    watcher: Watcher,
    rx: tokio::sync::broadcast::Receiver<Update>,
    pending: Vec<String>,
    ticker: tokio::time::Interval,
    last_frame: u64,
    last_tick: Instant,
    /// the hub has closed: the stream ends once `pending` is sent
    ending: bool,
    /// what the next tick sends of the [`LATEST_ONLY`] kinds
    held: Held,
}

/// The latest message of each [`LATEST_ONLY`] kind not yet sent, in the
/// order the kinds first came.
#[derive(Default)]
struct Held(Vec<Update>);

impl Held {
    /// Keep `u` for the next tick, in place of an older one of its kind.
    fn hold(&mut self, u: Update) {
        match self.0.iter_mut().find(|h| h.kind == u.kind) {
            Some(h) => *h = u,
            None => self.0.push(u),
        }
    }

    /// What is held, as one `batch` message (none when nothing is).
    fn release(&mut self) -> Option<String> {
        if self.0.is_empty() {
            return None;
        }
        let items: Vec<&str> = self.0.iter().map(|u| &*u.text).collect();
        let batch = format!("{{\"kind\":\"batch\",\"items\":[{}]}}", items.join(","));
        self.0.clear();
        Some(batch)
    }
}

async fn events(
    State(app): State<Arc<App>>,
    Query(q): Query<HashMap<String, String>>,
) -> Sse<impl futures_util::Stream<Item = Result<Event, Infallible>>> {
    let hub = &app.parts.hub;
    app.served.streams.fetch_add(1, Ordering::Relaxed);
    let client = q.get("client").cloned().filter(|c| !c.is_empty());
    if let Some(c) = &client {
        *app.streams
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .entry(c.clone())
            .or_insert(0) += 1;
    }
    let controller = app
        .controller
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    let hello = json!({
        "kind": "hello",
        "client": client,
        "controller": controller.is_some() && controller == client,
        "control_taken": controller.is_some(),
        "view_only": app.parts.access.view_only,
        "token_required": app.parts.access.token.is_some(),
        "fps": app.parts.fps,
        "server_ms": now_ms(),
    });
    let period = Duration::from_secs_f64(1.0 / app.parts.fps.clamp(0.2, 30.0));
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let st = Stream {
        rx: hub.subscribe(),
        pending: vec![hello.to_string(), hub.snapshot()],
        ticker,
        last_frame: 0,
        last_tick: Instant::now(),
        ending: false,
        held: Held::default(),
        watcher: Watcher {
            app: app.clone(),
            client,
        },
    };
    let s = futures_util::stream::unfold(st, |mut st| async move {
        loop {
            if !st.pending.is_empty() {
                let text = st.pending.remove(0);
                return Some((Ok(Event::default().data(text)), st));
            }
            if st.ending {
                return None;
            }
            tokio::select! {
                m = st.rx.recv() => match m {
                    Ok(u) if LATEST_ONLY.contains(&u.kind) => st.held.hold(u),
                    Ok(u) => {
                        if u.kind == super::hub::CLOSED {
                            // what was held goes out before the end
                            st.ending = true;
                            st.pending.extend(st.held.release());
                            st.pending.push(u.text.to_string());
                            continue;
                        }
                        return Some((Ok(Event::default().data(&*u.text)), st));
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                        st.pending.push(json!({"kind": "lagged", "missed": n}).to_string());
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Closed) => return None,
                },
                _ = st.ticker.tick() => {
                    st.pending.extend(st.held.release());
                    if let Some(f) = st.watcher.app.parts.hub.latest_frame()
                        && f.seq != st.last_frame
                    {
                        st.last_frame = f.seq;
                        st.pending.push(
                            json!({"kind": "frame", "seq": f.seq, "frame_id": f.frame_id}).to_string(),
                        );
                    }
                    if st.last_tick.elapsed() >= Duration::from_secs(1) {
                        st.last_tick = Instant::now();
                        st.pending.push(json!({"kind": "tick", "server_ms": now_ms()}).to_string());
                    }
                }
            }
        }
    });
    Sse::new(s).keep_alive(KeepAlive::default())
}

async fn frame(State(app): State<Arc<App>>) -> Response {
    match app.parts.hub.latest_frame() {
        Some(f) => {
            app.served.frames.fetch_add(1, Ordering::Relaxed);
            (
                [
                    (header::CONTENT_TYPE, "image/jpeg"),
                    (header::CACHE_CONTROL, "no-store"),
                ],
                f.jpeg.as_ref().clone(),
            )
                .into_response()
        }
        None => (StatusCode::NOT_FOUND, "no frame yet").into_response(),
    }
}

async fn status(State(app): State<Arc<App>>) -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        app.parts.hub.snapshot(),
    )
        .into_response()
}

async fn sim(State(app): State<Arc<App>>) -> Response {
    match &app.parts.sim_status {
        Some(f) => axum::Json(f()).into_response(),
        None => (StatusCode::NOT_FOUND, "not a dry run").into_response(),
    }
}

/// A refusal, as JSON with its reason in words.
fn refuse(code: StatusCode, why: &str) -> Response {
    (code, axum::Json(json!({"ok": false, "error": why}))).into_response()
}

fn header_str<'a>(h: &'a HeaderMap, name: &str) -> Option<&'a str> {
    h.get(name).and_then(|v| v.to_str().ok())
}

/// Whether the request may control at all: not view-only, and the token
/// when one is set.
fn check_token(app: &App, h: &HeaderMap) -> Result<(), Response> {
    if app.parts.access.view_only {
        return Err(refuse(
            StatusCode::FORBIDDEN,
            "this console is view-only (started with --view-only)",
        ));
    }
    if let Some(t) = &app.parts.access.token
        && header_str(h, "x-pickcell-token") != Some(t.as_str())
    {
        return Err(refuse(
            StatusCode::UNAUTHORIZED,
            "a control request needs the console's token (X-Pickcell-Token)",
        ));
    }
    Ok(())
}

async fn claim(State(app): State<Arc<App>>, h: HeaderMap) -> Response {
    if let Err(r) = check_token(&app, &h) {
        return r;
    }
    let Some(client) = header_str(&h, "x-pickcell-client").filter(|c| !c.is_empty()) else {
        return refuse(
            StatusCode::BAD_REQUEST,
            "X-Pickcell-Client: a claim must name its page",
        );
    };
    let watching = app
        .streams
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .contains_key(client);
    if !watching {
        return refuse(
            StatusCode::BAD_REQUEST,
            "a page claims control while it watches: open /api/events?client=ID first",
        );
    }
    let mut c = app.controller.lock().unwrap_or_else(|p| p.into_inner());
    match c.as_deref() {
        Some(other) if other != client => refuse(
            StatusCode::CONFLICT,
            "another page controls the cell: close it, or wait until it lets go",
        ),
        _ => {
            *c = Some(client.to_string());
            axum::Json(json!({"ok": true, "controller": true})).into_response()
        }
    }
}

async fn control(
    State(app): State<Arc<App>>,
    Path(action): Path<String>,
    h: HeaderMap,
    body: String,
) -> Response {
    if let Err(r) = check_token(&app, &h) {
        return r;
    }
    let hub = &app.parts.hub;
    let send = |c: Command| app.parts.commands.send(c).is_ok();
    if action == "estop" {
        // anyone allowed to control may stop the arm, controller or not
        let sent_ms = now_ms();
        let result = (app.parts.estop)();
        send(Command::EStop);
        return match result {
            Ok(()) => {
                hub.alarm(
                    "estop",
                    "E-STOP pressed on the console: motors off, the device is latched in ESTOP",
                    "look at the arm and clear what caused it, put the arm at its home pose by hand, then press Clear",
                );
                axum::Json(json!({"ok": true, "sent_ms": sent_ms})).into_response()
            }
            Err(e) => {
                hub.alarm(
                    "estop",
                    &format!("E-STOP could not be sent: {e}"),
                    "press the arm's own power switch now",
                );
                refuse(StatusCode::INTERNAL_SERVER_ERROR, &e)
            }
        };
    }
    let controller = app
        .controller
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    if controller.is_none() || header_str(&h, "x-pickcell-client") != controller.as_deref() {
        return refuse(
            StatusCode::CONFLICT,
            "this page does not hold control: claim it first (one page controls the cell at a time)",
        );
    }
    let args: Value = if body.trim().is_empty() {
        Value::Null
    } else {
        match serde_json::from_str(&body) {
            Ok(v) => v,
            Err(e) => return refuse(StatusCode::BAD_REQUEST, &format!("body: {e}")),
        }
    };
    let cmd = match action.as_str() {
        "start" => Command::Start,
        "pause" => Command::Pause,
        "stop" => {
            // motors off now, not after the cycle: the link stops the move
            app.parts
                .interrupt
                .store(true, std::sync::atomic::Ordering::SeqCst);
            Command::Stop
        }
        "clear" => Command::Clear,
        "classes" => match args.get("classes").and_then(Value::as_array) {
            Some(a) => Command::Classes(
                a.iter()
                    .filter_map(|v| v.as_str().map(str::to_string))
                    .collect(),
            ),
            None => {
                return refuse(
                    StatusCode::BAD_REQUEST,
                    "classes: the body must be {\"classes\": [names]}",
                );
            }
        },
        "pick" => match (
            args.get("x").and_then(Value::as_f64),
            args.get("y").and_then(Value::as_f64),
        ) {
            (Some(x), Some(y)) if x.is_finite() && y.is_finite() => Command::PickAt([x, y]),
            _ => {
                return refuse(
                    StatusCode::BAD_REQUEST,
                    "pick: the body must be {\"x\": px, \"y\": px}",
                );
            }
        },
        other => return refuse(StatusCode::NOT_FOUND, &format!("no control `{other}`")),
    };
    if !send(cmd) {
        return refuse(
            StatusCode::SERVICE_UNAVAILABLE,
            "the controller has ended; nothing more can be done from here",
        );
    }
    axum::Json(json!({"ok": true})).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn update(kind: &'static str, n: u32) -> Update {
        Update {
            kind,
            text: Arc::from(json!({"kind": kind, "n": n}).to_string()),
        }
    }

    #[test]
    fn a_stream_sends_the_latest_of_each_kind_once_a_tick_in_one_batch() {
        let mut held = Held::default();
        assert_eq!(held.release(), None, "nothing held, nothing sent");
        held.hold(update("pose", 1));
        held.hold(update("device", 2));
        held.hold(update("pose", 3));
        let batch: Value = serde_json::from_str(&held.release().unwrap()).unwrap();
        assert_eq!(batch["kind"], "batch");
        // the older pose replaced in its place, the device's state kept
        assert_eq!(
            batch["items"],
            json!([{"kind": "pose", "n": 3}, {"kind": "device", "n": 2}])
        );
        assert_eq!(held.release(), None, "sent once");
    }

    #[test]
    fn the_server_counts_the_pictures_and_the_event_streams_it_sent() {
        let hub = Hub::new();
        let (tx, _rx) = std::sync::mpsc::channel();
        let parts = ServerParts {
            hub: hub.clone(),
            commands: tx,
            estop: Arc::new(|| Ok(())),
            access: Access::default(),
            fps: 5.0,
            sim_status: None,
            interrupt: Arc::new(std::sync::atomic::AtomicBool::new(false)),
        };
        let server = start("127.0.0.1:0".parse().unwrap(), parts).unwrap();
        let addr = server.addr;
        let get = |path: &str| {
            use std::io::{Read, Write};
            let mut c = std::net::TcpStream::connect(addr).unwrap();
            c.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
            write!(
                c,
                "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
            )
            .unwrap();
            let mut head = [0u8; 12];
            c.read_exact(&mut head).unwrap();
            String::from_utf8_lossy(&head[9..12]).into_owned()
        };
        // no picture yet: refused, and not counted
        assert_eq!(get("/api/frame.jpg"), "404");
        hub.frame("f1", vec![0xff, 0xd8, 0xff, 0xd9]);
        assert_eq!(get("/api/frame.jpg"), "200");
        assert_eq!(get("/api/frame.jpg"), "200");
        assert_eq!(get("/api/events?client=a"), "200");
        assert_eq!(
            server.stop(),
            Served {
                streams: 1,
                frames: 2
            }
        );
    }
}
