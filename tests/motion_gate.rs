//! Nothing but the motion gate writes a MOVE (issue 17 item 3).
//!
//! The compiler enforces most of it: `ArmDriver::run_move` takes a
//! `GateToken` that only `cell::gate` can make (its doc tests show that a
//! pass made anywhere else does not compile). What the type cannot stop is
//! code that reaches past the cell to the link and sends a MOVE there; this
//! test reads every file of the crate and fails on any that does.

use std::fs;
use std::path::{Path, PathBuf};

/// Each way to put a MOVE on the wire or through a driver, and the only
/// files (under src/) that may contain it.
const RULES: &[(&str, &[&str])] = &[
    // the link's own MOVE: defined in the client, sent by the cell's one
    // adapter, which the gate drives
    ("start_move(", &["link/client.rs"]),
    ("move_and_wait(", &["link/client.rs", "cell/drive.rs"]),
    // the request itself: built by the client, parsed by the codec and by
    // the simulated device that answers it
    (
        "Request::Move(",
        &["link/client.rs", "link/protocol.rs", "sim/device.rs"],
    ),
    // a driver's MOVE: only the gate calls it
    (".run_move(", &["cell/gate/mod.rs"]),
    (
        "GateToken::new(",
        &["cell/gate/mod.rs", "cell/gate/token.rs"],
    ),
];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// The source without its comments and without its `#[cfg(test)]` module
/// (unit tests may drive their own fakes).
fn code(text: &str) -> String {
    let body = match text.find("#[cfg(test)]\nmod tests") {
        Some(i) => &text[..i],
        None => text,
    };
    body.lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Every rule broken by the files (path under src/, source).
fn offenders(files: &[(String, String)]) -> Vec<String> {
    let mut bad = Vec::new();
    for (rel, text) in files {
        let text = code(text);
        for (pattern, allowed) in RULES {
            if text.contains(pattern) && !allowed.contains(&rel.as_str()) {
                bad.push(format!("src/{rel} contains `{pattern}`"));
            }
        }
    }
    bad
}

/// The crate's sources: (path under src/, text).
fn sources() -> Vec<(String, String)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    assert!(files.len() > 40, "the crate's sources were not found");
    files
        .iter()
        .map(|f| {
            let rel = f
                .strip_prefix(&src)
                .unwrap()
                .to_string_lossy()
                .replace('\\', "/");
            (rel, fs::read_to_string(f).unwrap())
        })
        .collect()
}

#[test]
fn only_the_gate_writes_a_move() {
    let bad = offenders(&sources());
    assert!(bad.is_empty(), "a MOVE outside the motion gate: {bad:#?}");
}

#[test]
fn the_rules_see_the_moves_they_allow_and_catch_any_other() {
    // every rule matches where it is allowed (or the pattern went stale and
    // the test above would pass for nothing)
    let files = sources();
    for (pattern, allowed) in RULES {
        let seen = files
            .iter()
            .any(|(rel, text)| allowed.contains(&rel.as_str()) && code(text).contains(pattern));
        assert!(seen, "`{pattern}` is in none of {allowed:?}");
    }
    // a jog that wrote its MOVE to the link itself, as `jog` once did, and
    // a driver called past the gate, are caught; the same in a comment is not
    let stray = |text: &str| offenders(&[("cli/link.rs".to_string(), text.to_string())]);
    assert_eq!(
        stray("fn jog(l: &mut L) { let out = l.move_and_wait(cmd)?; }").len(),
        1
    );
    assert_eq!(
        stray("fn f(d: &mut D) { d.run_move(&cmd, pass)?; }").len(),
        1
    );
    assert!(stray("// l.move_and_wait(cmd) was here\nfn f() {}").is_empty());
}
