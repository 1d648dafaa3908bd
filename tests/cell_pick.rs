//! `pickcell pick` against `pickcell sim-device` in another process, with
//! pictures standing in for the camera: the cycle runs over the real serial
//! path, Ctrl-C sends the e-stop byte, leaves the motors off and exits
//! non-zero, and a device that dies mid-cycle ends the pick with a link
//! fault naming the port.

#![cfg(feature = "sim")]

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pickcell"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

struct Device(Child);
impl Drop for Device {
    fn drop(&mut self) {
        if let Ok(Some(_)) = self.0.try_wait() {
            return; // already ended (a test killed it)
        }
        unsafe { libc::kill(self.0.id() as i32, libc::SIGINT) };
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
    }
}

fn start_device(link: &Path, speed: &str) -> Device {
    let child = bin()
        .args(["sim-device", "--seed", "3", "--speed", speed, "--link"])
        .arg(link)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("sim-device starts");
    let t = Instant::now();
    while !link.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(20),
            "no pty link appeared"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    Device(child)
}

fn scene(dir: &Path) -> std::path::PathBuf {
    common::scene_png(dir, 2, 5)
}

#[test]
fn a_pick_runs_its_moves_over_the_port_and_reports_the_outcome() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("tty");
    let _dev = start_device(&link, "50");
    let img = scene(dir.path());
    let out = bin()
        .args(["pick", "--cycles", "1", "--home-confirmed", "--port"])
        .arg(&link)
        .arg("--camera")
        .arg(&img)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // One picture: the gripper-marker look at the approach finds no second
    // one, so the pick ends `camera_failed` (exit 3) after real moves on the
    // device, out to the approach and back home, without descending blind.
    assert_eq!(out.status.code(), Some(3), "{stdout}\n{stderr}");
    let line = stdout
        .lines()
        .find(|l| l.starts_with("cycle 1/1:"))
        .expect(&stdout);
    assert!(line.contains("camera_failed"), "{line}");
    assert!(line.contains("gripper marker"), "{line}");
    let moves: usize = line
        .split(", ")
        .find_map(|p| p.strip_suffix(" moves").and_then(|n| n.parse().ok()))
        .expect(line);
    assert!(moves >= 2, "{line}");
    // the device is fine and idle afterwards
    let st = bin()
        .args(["status", "--port"])
        .arg(&link)
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&st.stdout);
    assert!(s.contains("IDLE"), "{s}");
}

/// Start `pickcell pick --cycles N` on `link` with `img` as the camera, do
/// `interrupt` to it (given its pid) `into_pick` after its cycle started the
/// pick motion (seen in its debug log, however long it took to load its
/// models; at speed 1 the first moves take seconds), and wait at most 20 s
/// for it to exit. Returns the exit code, stdout and stderr.
fn pick_interrupted(
    link: &Path,
    img: &Path,
    cycles: &str,
    into_pick: Duration,
    interrupt: impl FnOnce(u32),
) -> (Option<i32>, String, String) {
    use std::io::BufRead;
    let mut child = bin()
        .args(["pick", "--cycles", cycles, "--home-confirmed", "--port"])
        .arg(link)
        .arg("--camera")
        .arg(img)
        .env("RUST_LOG", "warn,pickcell::cell::cycle=debug")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (moving_tx, moving) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut kept = String::new();
        for line in std::io::BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if line.contains("Execute(Pick)") {
                let _ = moving_tx.send(());
            }
            // the cycle's debug log is not part of what the operator reads
            if !line.contains("DEBUG") {
                kept.push_str(&line);
                kept.push('\n');
            }
        }
        kept
    });
    moving
        .recv_timeout(Duration::from_secs(60))
        .expect("the pick motion started");
    std::thread::sleep(into_pick);
    interrupt(child.id());
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t.elapsed() < Duration::from_secs(20), "pick did not stop");
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = child.wait_with_output().unwrap();
    (
        status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        reader.join().unwrap(),
    )
}

#[test]
fn ctrl_c_sends_the_estop_and_exits_non_zero() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("tty");
    let _dev = start_device(&link, "1");
    let img = scene(dir.path());
    // interrupt during the first move
    let half_s = Duration::from_millis(500);
    let (code, _, stderr) = pick_interrupted(&link, &img, "1", half_s, |pid| unsafe {
        libc::kill(pid as i32, libc::SIGINT);
    });
    assert_eq!(code, Some(130), "{stderr}");
    assert!(stderr.contains("e-stop sent"), "{stderr}");
    // the device latched the e-stop: motors off until RESET
    let st = bin()
        .args(["status", "--port"])
        .arg(&link)
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&st.stdout);
    assert!(s.contains("ESTOP"), "{s}");
}

#[test]
fn a_device_killed_mid_cycle_ends_the_pick_with_a_link_fault_naming_the_port() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("tty");
    let mut dev = start_device(&link, "1");
    let img = scene(dir.path());
    // the device dies during the first move
    let half_s = Duration::from_millis(500);
    let (code, stdout, stderr) = pick_interrupted(&link, &img, "2", half_s, |_| {
        dev.0.kill().unwrap();
        dev.0.wait().unwrap();
    });
    assert_eq!(code, Some(1), "{stdout}\n{stderr}");
    // one cycle line with the fault, naming the port; no second cycle
    let port = link.display().to_string();
    let lines: Vec<&str> = stdout.lines().filter(|l| l.starts_with("cycle ")).collect();
    assert_eq!(lines.len(), 1, "{stdout}");
    assert!(lines[0].starts_with("cycle 1/2: link_fault"), "{stdout}");
    assert!(lines[0].contains(&port), "{stdout}");
    // and one line on stderr saying where the cell stopped
    let errs: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("pickcell:"))
        .collect();
    assert_eq!(errs.len(), 1, "{stderr}");
    assert!(errs[0].contains("LinkFault"), "{stderr}");
    eprintln!("device killed: {}\n{}", lines[0], errs[0]);
}
