//! The operator's console (`pickcell serve --dry-run`), from the outside:
//! its HTTP rules (token, one controlling page), and a real browser
//! (Debian's headless Chromium through `chromedriver`, W3C WebDriver)
//! that loads the page, sees a camera frame, starts a cycle and sees its
//! row, presses E-STOP and measures how soon the twin's device latched,
//! and is refused a control request without the token.

#![cfg(feature = "sim")]

mod common;

use std::io::{BufRead, BufReader, Read};
use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

const TOKEN: &str = "test-token-7f3a";

/// A `pickcell serve --dry-run` on a free port; killed when dropped.
struct Serve {
    child: Child,
    base: String,
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Start the console on the twin with `extra` arguments and wait until it
/// says where it listens.
fn serve(extra: &[&str]) -> Serve {
    let report = tempfile::tempdir().unwrap().keep();
    let mut args = vec!["--dry-run", "--speed", "20", "--report"];
    let report = report.display().to_string();
    args.push(&report);
    args.extend_from_slice(extra);
    serve_with(&args)
}

/// Start `pickcell serve ARGS` on a free port and wait until it says where
/// it listens.
fn serve_with(args: &[&str]) -> Serve {
    let port = free_port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .arg("serve")
        .arg("--bind")
        .arg(format!("127.0.0.1:{port}"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("serve: {line}");
            if line.starts_with("pickcell console: http://") {
                let _ = tx.send(line);
            }
        }
    });
    let line = rx
        .recv_timeout(Duration::from_secs(120))
        .expect("serve did not say where it listens");
    assert!(line.contains(&format!("127.0.0.1:{port}")), "{line}");
    Serve {
        child,
        base: format!("http://127.0.0.1:{port}"),
    }
}

fn post(url: &str, headers: &[(&str, &str)]) -> (u16, Value) {
    let mut r = ureq::post(url);
    for (k, v) in headers {
        r = r.set(k, v);
    }
    match r.send_string("") {
        Ok(resp) => (resp.status(), resp.into_json().unwrap_or(Value::Null)),
        Err(ureq::Error::Status(code, resp)) => (code, resp.into_json().unwrap_or(Value::Null)),
        Err(e) => panic!("{url}: {e}"),
    }
}

/// Open a page's event stream (so that it may claim control) and keep it
/// open on a thread while the returned guard lives; the first event it
/// reads comes back.
fn watch(base: &str, client: &str) -> (std::thread::JoinHandle<()>, Value) {
    let resp = ureq::get(&format!("{base}/api/events?client={client}"))
        .call()
        .unwrap();
    let mut reader = BufReader::new(resp.into_reader());
    let mut line = String::new();
    loop {
        line.clear();
        reader.read_line(&mut line).unwrap();
        if let Some(d) = line.strip_prefix("data: ") {
            let first: Value = serde_json::from_str(d.trim()).unwrap();
            // the page stays open for the whole test (a closed stream lets
            // go of control): until the server ends it, or ten minutes
            let h = std::thread::spawn(move || {
                let mut sink = [0u8; 4096];
                let deadline = Instant::now() + Duration::from_secs(600);
                while Instant::now() < deadline {
                    if reader.read(&mut sink).unwrap_or(0) == 0 {
                        break;
                    }
                }
            });
            return (h, first);
        }
    }
}

#[test]
fn control_needs_the_token_and_one_page_controls_at_a_time() {
    let s = serve(&["--token", TOKEN, "--cycles", "1"]);
    let base = &s.base;
    // watching needs no token
    let status: Value = ureq::get(&format!("{base}/api/status"))
        .call()
        .unwrap()
        .into_json()
        .unwrap();
    assert_eq!(status["kind"], "snapshot");
    assert_eq!(status["control"]["phase"], "idle", "{status}");
    let (_a, hello) = watch(base, "page-a");
    assert_eq!(hello["kind"], "hello");
    assert_eq!(hello["token_required"], true);
    // no token, a wrong token: refused, nothing started
    let (code, body) = post(
        &format!("{base}/api/control/start"),
        &[("X-Pickcell-Client", "page-a")],
    );
    assert_eq!(code, 401, "{body}");
    let (code, _) = post(
        &format!("{base}/api/claim"),
        &[
            ("X-Pickcell-Client", "page-a"),
            ("X-Pickcell-Token", "wrong-token"),
        ],
    );
    assert_eq!(code, 401);
    let (code, _) = post(
        &format!("{base}/api/control/estop"),
        &[("X-Pickcell-Client", "page-a")],
    );
    assert_eq!(code, 401, "an e-stop without the token is refused too");
    // a page that does not watch cannot claim
    let (code, _) = post(
        &format!("{base}/api/claim"),
        &[("X-Pickcell-Client", "page-z"), ("X-Pickcell-Token", TOKEN)],
    );
    assert_eq!(code, 400);
    // the first page claims; the second is refused, and cannot start
    let (code, body) = post(
        &format!("{base}/api/claim"),
        &[("X-Pickcell-Client", "page-a"), ("X-Pickcell-Token", TOKEN)],
    );
    assert_eq!(code, 200, "{body}");
    let (_b, _) = watch(base, "page-b");
    let (code, body) = post(
        &format!("{base}/api/claim"),
        &[("X-Pickcell-Client", "page-b"), ("X-Pickcell-Token", TOKEN)],
    );
    assert_eq!(code, 409, "{body}");
    let (code, _) = post(
        &format!("{base}/api/control/start"),
        &[("X-Pickcell-Client", "page-b"), ("X-Pickcell-Token", TOKEN)],
    );
    assert_eq!(code, 409);
    // nothing ran: no row, still idle
    let status: Value = ureq::get(&format!("{base}/api/status"))
        .call()
        .unwrap()
        .into_json()
        .unwrap();
    assert_eq!(status["rows"].as_array().map(Vec::len), Some(0));
    assert_eq!(status["control"]["phase"], "idle");
}

/// `pickcell ARGS` fails at once with exit code `code`: its one-line
/// message.
fn refused(args: &[&str], code: i32) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .args(args)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(code));
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(err.lines().count(), 1, "{err}");
    err
}

#[test]
fn an_address_others_can_reach_needs_a_token() {
    let err = refused(&["serve", "--dry-run", "--bind", "0.0.0.0:0"], 1);
    assert!(
        err.contains("--bind 0.0.0.0:0") && err.contains("--token"),
        "{err}"
    );
}

#[test]
fn a_real_cells_console_refuses_the_dry_runs_options() {
    // a usage error, before anything is opened: the options given named
    for (args, given) in [
        (&["--seed", "2", "--surface", "carpet"][..], "--seed <SEED>"),
        // at its default value too: it would be ignored all the same
        (&["--seed", "1"][..], "--seed <SEED>"),
        (&["--calibrate-motors"][..], "--calibrate-motors"),
    ] {
        let mut all = vec!["serve", "--port", "/dev/null"];
        all.extend_from_slice(args);
        let err = refused(&all, 2);
        assert!(err.contains("--dry-run") && err.contains(given), "{err}");
    }
}

/// A W3C WebDriver session on a `chromedriver` of its own.
struct Browser {
    driver: Child,
    url: String,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = ureq::delete(&self.url).call();
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

fn wd(method: &str, url: &str, body: Option<Value>) -> Value {
    let r = ureq::request(method, url);
    let resp = match body {
        Some(b) => r.send_json(b),
        None => r.call(),
    };
    match resp {
        Ok(r) => r.into_json::<Value>().unwrap()["value"].clone(),
        Err(ureq::Error::Status(code, r)) => {
            panic!(
                "WebDriver {method} {url}: {code} {}",
                r.into_string().unwrap_or_default()
            )
        }
        Err(e) => panic!("WebDriver {method} {url}: {e}"),
    }
}

impl Browser {
    fn start() -> Browser {
        let port = free_port();
        let driver = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver (Debian's chromium-driver, installed by scripts/setup.sh)");
        let base = format!("http://127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(30);
        while ureq::get(&format!("{base}/status")).call().is_err() {
            assert!(Instant::now() < deadline, "chromedriver did not start");
            std::thread::sleep(Duration::from_millis(100));
        }
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"args": [
                "--headless=new", "--no-sandbox", "--disable-gpu",
                "--disable-dev-shm-usage", "--window-size=1280,1100"
            ]}
        }}});
        let session = wd("POST", &format!("{base}/session"), Some(caps));
        let id = session["sessionId"].as_str().unwrap().to_string();
        Browser {
            driver,
            url: format!("{base}/session/{id}"),
        }
    }

    fn go(&self, url: &str) {
        wd(
            "POST",
            &format!("{}/url", self.url),
            Some(json!({"url": url})),
        );
    }

    fn js(&self, script: &str) -> Value {
        wd(
            "POST",
            &format!("{}/execute/sync", self.url),
            Some(json!({"script": script, "args": []})),
        )
    }

    /// Run `script` until it returns something other than null or false.
    fn until(&self, what: &str, secs: u64, script: &str) -> Value {
        let deadline = Instant::now() + Duration::from_secs(secs);
        loop {
            let v = self.js(script);
            if !(v.is_null() || v == json!(false)) {
                return v;
            }
            assert!(Instant::now() < deadline, "{what}: not within {secs} s");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn click(&self, css: &str) {
        let el = wd(
            "POST",
            &format!("{}/element", self.url),
            Some(json!({"using": "css selector", "value": css})),
        );
        let id = el
            .as_object()
            .and_then(|m| m.values().next())
            .and_then(Value::as_str)
            .unwrap()
            .to_string();
        wd(
            "POST",
            &format!("{}/element/{id}/click", self.url),
            Some(json!({})),
        );
    }

    fn screenshot(&self, path: &std::path::Path) {
        use base64::Engine;
        let b64 = wd("GET", &format!("{}/screenshot", self.url), None);
        let png = base64::engine::general_purpose::STANDARD
            .decode(b64.as_str().unwrap())
            .unwrap();
        std::fs::write(path, png).unwrap();
    }
}

#[test]
fn a_browser_runs_a_cycle_and_its_estop_latches_the_device_within_100_ms() {
    let s = serve(&["--token", TOKEN, "--cycles", "3"]);
    let b = Browser::start();
    b.go(&format!("{}/?token={TOKEN}", s.base));
    // the page loads, a camera frame appears, the page takes control
    b.until(
        "the page",
        30,
        "return document.title === 'pickcell console'",
    );
    b.until(
        "a camera frame",
        60,
        "return window.pickcell && window.pickcell.img ? window.pickcell.frameId : null",
    );
    b.until("control", 30, "return window.pickcell.controller");
    // a control request from the page without the token is refused
    let code = b.until(
        "a request without the token",
        30,
        "if (window.__nt === undefined) { window.__nt = null; \
         fetch('/api/control/start', {method: 'POST', headers: {'X-Pickcell-Client': 'x'}}) \
         .then(r => window.__nt = r.status); } return window.__nt;",
    );
    assert_eq!(code, json!(401));
    assert_eq!(b.js("return window.pickcell.rows.length"), json!(0));
    // Start: a dry-run cycle ends in a new row of the table
    b.click("#start");
    let row = b.until(
        "a row in the table",
        300,
        "const t = document.querySelector('#rows tbody tr'); return t ? t.innerText : null",
    );
    assert!(row.as_str().unwrap().starts_with('1'), "{row}");
    // the chosen part was drawn while its cycle ran, before its row
    assert_eq!(b.js("return window.pickcell.firstTargetRows"), json!(0));
    let outcome = b.js("return window.pickcell.rows[0].outcome");
    assert!(outcome.is_string(), "{outcome}");
    // the device's state and the link's health are shown
    b.until(
        "the device's state",
        30,
        "return ['IDLE','MOVING'].includes(document.getElementById('device').textContent)",
    );
    std::fs::create_dir_all(env!("CARGO_TARGET_TMPDIR")).unwrap();
    b.screenshot(&std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("console.png"));
    // E-STOP: the twin's device latches within 100 ms of the click
    b.click("#estop");
    let clicked = b
        .until(
            "the click's time",
            10,
            "return window.pickcell.estopClickMs || null",
        )
        .as_u64()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let latched = loop {
        let sim: Value = ureq::get(&format!("{}/api/sim", s.base))
            .call()
            .unwrap()
            .into_json()
            .unwrap();
        if let Some(t) = sim["estop_unix_ms"].as_u64() {
            assert_eq!(sim["state"], "Estop", "{sim}");
            break t;
        }
        assert!(Instant::now() < deadline, "the device never latched: {sim}");
        std::thread::sleep(Duration::from_millis(20));
    };
    let ms = latched as i64 - clicked as i64;
    eprintln!("E-STOP: click to the device's ESTOP {ms} ms");
    assert!(
        (0..=100).contains(&ms),
        "click to ESTOP {ms} ms, not within 100"
    );
    // the page shows the latch and says how to clear it
    b.until(
        "ESTOP on the page",
        30,
        "return document.getElementById('device').textContent === 'ESTOP' \
         && getComputedStyle(document.getElementById('clearhelp')).display !== 'none'",
    );
    let help = b.js("return document.getElementById('clearhelp').innerText");
    assert!(help.as_str().unwrap().contains("home"), "{help}");
    b.screenshot(&std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("console-estop.png"));
}

fn status(base: &str) -> Value {
    ureq::get(&format!("{base}/api/status"))
        .call()
        .unwrap()
        .into_json()
        .unwrap()
}

#[test]
fn stop_ends_the_running_move_and_nothing_moves_until_start() {
    let s = serve(&["--cycles", "2", "--start"]);
    let base = &s.base;
    let (_w, _) = watch(base, "page-s");
    let (code, _) = post(
        &format!("{base}/api/claim"),
        &[("X-Pickcell-Client", "page-s")],
    );
    assert_eq!(code, 200);
    // wait for a move to run
    let deadline = Instant::now() + Duration::from_secs(120);
    while status(base)["device"]["state"] != "MOVING" {
        assert!(Instant::now() < deadline, "no move within 120 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (code, _) = post(
        &format!("{base}/api/control/stop"),
        &[("X-Pickcell-Client", "page-s")],
    );
    assert_eq!(code, 200);
    // the cycle ends stopped, and the device is idle, not latched
    let deadline = Instant::now() + Duration::from_secs(30);
    let row = loop {
        let st = status(base);
        if let Some(r) = st["rows"].as_array().and_then(|r| r.first()) {
            break r.clone();
        }
        assert!(Instant::now() < deadline, "no row after Stop: {st}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_ne!(row["outcome"], "success", "{row}");
    let msg = row["message"].as_str().unwrap_or("");
    assert!(msg.contains("stopped"), "{row}");
    let sim: Value = ureq::get(&format!("{base}/api/sim"))
        .call()
        .unwrap()
        .into_json()
        .unwrap();
    assert_eq!(sim["state"], "Idle", "{sim}");
    assert!(sim["estop_unix_ms"].is_null(), "{sim}");
    // no move is started after it
    let moves = status(base)["device"]["link"]["moves"].clone();
    std::thread::sleep(Duration::from_secs(2));
    let st = status(base);
    assert_eq!(st["device"]["link"]["moves"], moves, "{st}");
    assert_eq!(st["rows"].as_array().map(Vec::len), Some(1), "{st}");
    assert_eq!(st["control"]["phase"], "halted", "{st}");
}

/// `pickcell sim-device` in another process, on a pty linked at `link`:
/// a device the console can only reach as a real one, over its port.
struct Device(Child);

impl Drop for Device {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_real_cell_waits_for_home_on_the_page_and_takes_its_estop() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("tty");
    let device = Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .args(["sim-device", "--seed", "3", "--speed", "20", "--link"])
        .arg(&link)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let _device = Device(device);
    let t = Instant::now();
    while !link.exists() {
        assert!(t.elapsed() < Duration::from_secs(20), "no pty link");
        std::thread::sleep(Duration::from_millis(20));
    }
    // a picture stands in for the camera
    let scene = common::scene_png(dir.path(), 2, 4);
    let s = serve_with(&[
        "--port",
        link.to_str().unwrap(),
        "--camera",
        scene.to_str().unwrap(),
        "--token",
        TOKEN,
    ]);
    let base = &s.base;
    let auth = [("X-Pickcell-Client", "page-r"), ("X-Pickcell-Token", TOKEN)];
    let (_w, _) = watch(base, "page-r");
    assert_eq!(post(&format!("{base}/api/claim"), &auth).0, 200);
    // not a dry run: nothing of a twin to read
    assert!(matches!(
        ureq::get(&format!("{base}/api/sim")).call(),
        Err(ureq::Error::Status(404, _))
    ));
    // Start before the operator confirmed home: nothing moves, and the
    // page says what to do
    assert_eq!(post(&format!("{base}/api/control/start"), &auth).0, 200);
    let deadline = Instant::now() + Duration::from_secs(20);
    let st = loop {
        let st = status(base);
        if st["control"]["phase"] == "halted" {
            break st;
        }
        assert!(Instant::now() < deadline, "{st}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(st["control"]["cell"], "WaitHome", "{st}");
    assert_eq!(st["rows"].as_array().map(Vec::len), Some(0));
    let alarm = st["alarms"]
        .as_array()
        .and_then(|a| a.last())
        .cloned()
        .unwrap();
    assert!(alarm["fix"].as_str().unwrap().contains("home"), "{alarm}");
    assert_eq!(st["device"]["link"]["moves"], 0, "{st}");
    // Clear (the arm at home): the cell is ready and waits for Start
    assert_eq!(post(&format!("{base}/api/control/clear"), &auth).0, 200);
    let deadline = Instant::now() + Duration::from_secs(20);
    while status(base)["control"]["cell"] != "Ready" {
        assert!(Instant::now() < deadline, "{}", status(base));
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(status(base)["control"]["phase"], "idle");
    // E-STOP on the real port's second handle: the device latches, and the
    // controller hears it confirmed
    assert_eq!(post(&format!("{base}/api/control/estop"), &auth).0, 200);
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let st = status(base);
        if st["device"]["state"] == "ESTOP" && st["control"]["cell"] == "EStopped" {
            break;
        }
        assert!(Instant::now() < deadline, "{st}");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(status(base)["device"]["link"]["moves"], 0);
}

#[test]
fn pause_lets_the_cycle_finish_then_waits_for_start() {
    let s = serve(&["--cycles", "3", "--start"]);
    let base = &s.base;
    let (_w, _) = watch(base, "page-p");
    let auth = [("X-Pickcell-Client", "page-p")];
    assert_eq!(post(&format!("{base}/api/claim"), &auth).0, 200);
    let deadline = Instant::now() + Duration::from_secs(120);
    while status(base)["device"]["state"] != "MOVING" {
        assert!(Instant::now() < deadline, "no move within 120 s");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(post(&format!("{base}/api/control/pause"), &auth).0, 200);
    // the cycle that ran ends as it would have, then the cell waits
    let deadline = Instant::now() + Duration::from_secs(120);
    let st = loop {
        let st = status(base);
        if st["control"]["phase"] == "paused" {
            break st;
        }
        assert!(Instant::now() < deadline, "{st}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(st["rows"].as_array().map(Vec::len), Some(1), "{st}");
    assert_eq!(st["control"]["cell"], "Ready", "{st}");
    // Clear on a cell that is not stopped is refused: it would confirm a
    // home pose the arm is not at
    assert_eq!(post(&format!("{base}/api/control/clear"), &auth).0, 200);
    std::thread::sleep(Duration::from_secs(2));
    let st = status(base);
    assert_eq!(st["rows"].as_array().map(Vec::len), Some(1), "{st}");
    let alarm = st["alarms"].as_array().and_then(|a| a.last()).cloned();
    assert!(
        alarm
            .as_ref()
            .is_some_and(|a| a["text"].as_str().unwrap_or("").contains("Clear refused")),
        "{alarm:?}"
    );
    // Start goes on with the next cycle
    assert_eq!(post(&format!("{base}/api/control/start"), &auth).0, 200);
    let deadline = Instant::now() + Duration::from_secs(120);
    while status(base)["rows"].as_array().map_or(0, Vec::len) < 2 {
        assert!(Instant::now() < deadline, "{}", status(base));
        std::thread::sleep(Duration::from_millis(100));
    }
    let st = status(base);
    assert!(st["rows"][1]["intervention"].is_null(), "{st}");
}
