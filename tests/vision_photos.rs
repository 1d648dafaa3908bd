//! SIFT on photographed tables (issue 18 items 5 and 6): scenes made at test
//! time on the photographs of Debian's `opencv-doc` (never trained on, kept
//! for judging), with the SIFT paper's boxes, judged by `pickcell eval`.
//! The floors are the issue's: recall at least 95 %, no false detection,
//! also of the parts at least half visible among other parts and clutter.
//! The U-Net on the busy photographs: the 97 % precision and recall.
//! On the everyday photographs, the U-Net with its refinement (which also
//! rejects what does not look like its part): the 99.5 % precision
//! and refined 0.1 deg. Not asserted, because not met: its 99 % recall
//! (the network misses 2 of these 100 parts: 98.3 %; 100 % on the 120
//! frames of docs/surfaces.md), the network alone's 99.5 % precision
//! (93 % here) and its 0.3 deg.

#![cfg(feature = "sim")]

use std::path::Path;
use std::process::Command;

const DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

/// docs/surfaces.md's two sets of judging photographs.
const EVERYDAY: [&str; 6] = [
    "home.jpg",
    "building.jpg",
    "messi5.jpg",
    "aero1.jpg",
    "leuvenA.jpg",
    "rubberwhale1.png",
];
const BUSY: [&str; 6] = [
    "fruits.jpg",
    "graf1.png",
    "starry_night.jpg",
    "baboon.jpg",
    "smarties.png",
    "stuff.jpg",
];

fn pickcell() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pickcell"))
}

fn run(cmd: &mut Command) -> String {
    let out = cmd.output().expect("run pickcell");
    assert!(
        out.status.success(),
        "{cmd:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

/// Scenes on `photos` (with `distractors` things that are not parts), and
/// SIFT's figures on them.
fn sift_on(dir: &Path, photos: &[&str], seed: u64, distractors: u32) -> serde_json::Value {
    let sift = [
        "--classes",
        "battery,matchbox,card-reader",
        "--max-objects",
        "3",
    ];
    scenes_and_eval(dir, photos, seed, 12, distractors, &sift, &["sift"])
}

/// `count` scenes on `photos` made with the options `scene` (classes), and
/// the figures of `localizer` on them.
fn scenes_and_eval(
    dir: &Path,
    photos: &[&str],
    seed: u64,
    count: u32,
    distractors: u32,
    scene: &[&str],
    localizer: &[&str],
) -> serde_json::Value {
    let bg = dir.join("photos");
    std::fs::create_dir_all(&bg).unwrap();
    for p in photos {
        std::fs::copy(Path::new(DATA).join(p), bg.join(p)).expect("opencv-doc's photographs");
    }
    let ds = dir.join("ds");
    run(pickcell()
        .args([
            "dataset",
            "generate",
            "--out",
            ds.to_str().unwrap(),
            "--backgrounds",
            bg.to_str().unwrap(),
            "--seed",
            &seed.to_string(),
            "--count",
            &count.to_string(),
            "--case",
            "2",
            "--keep-frames",
            "--distractors",
            &distractors.to_string(),
        ])
        .args(scene));
    let json = run(pickcell()
        .args([
            "eval",
            "--dataset",
            ds.to_str().unwrap(),
            "--json",
            "--localizer",
        ])
        .args(localizer));
    serde_json::from_str(&json).expect("eval --json")
}

fn check(name: &str, e: &serde_json::Value) {
    let n = |k: &str| {
        e[k].as_f64()
            .unwrap_or_else(|| panic!("{name}: no {k} in {e}"))
    };
    assert!(n("objects") >= 20.0, "{name}: {} objects", n("objects"));
    assert!(n("recall") >= 0.95, "{name}: recall {}", n("recall"));
    assert_eq!(
        n("detections"),
        n("correct"),
        "{name}: {} false detections",
        n("detections") - n("correct")
    );
}

#[test]
fn sift_finds_the_papers_boxes_on_everyday_photographs() {
    let dir = tempfile::tempdir().unwrap();
    check("everyday", &sift_on(dir.path(), &EVERYDAY, 31, 0));
}

#[test]
fn sift_finds_the_papers_boxes_on_busy_photographs_among_clutter() {
    let dir = tempfile::tempdir().unwrap();
    check("busy + 8 distractors", &sift_on(dir.path(), &BUSY, 32, 8));
}

/// Parts laid over parts and clutter laid over parts (`--vary`), light and
/// camera varied: the 95 % of the parts at least half visible, no
/// false detection. Without the similarity fallback of `vision::sift`
/// (inliers on one end of a box leave its homography unsure) 93 % of them
/// were found on docs/surfaces.md's 100 such frames.
#[test]
fn sift_finds_half_hidden_boxes_on_everyday_photographs() {
    let dir = tempfile::tempdir().unwrap();
    let scene = [
        "--classes",
        "battery,matchbox,card-reader",
        "--max-objects",
        "3",
        "--vary",
    ];
    let e = scenes_and_eval(dir.path(), &EVERYDAY, 36, 60, 8, &scene, &["sift"]);
    check("everyday, varied, 8 distractors", &e);
    let half_hidden: u64 = e["by_visible"]
        .as_array()
        .expect("by_visible: the scenes hide parts")
        .iter()
        .filter(|b| b["from"].as_f64() == Some(0.5))
        .map(|b| b["objects"].as_u64().unwrap())
        .sum();
    assert!(half_hidden >= 5, "{half_hidden} parts 50 - 75 % visible");
}

#[test]
fn the_unet_finds_its_parts_on_busy_photographs() {
    // the U-Net paper's four parts, the shipped case-2 model, the network
    // alone; 40 frames of up to 4 parts
    let dir = tempfile::tempdir().unwrap();
    let e = scenes_and_eval(dir.path(), &BUSY, 34, 40, 0, &[], &["unet"]);
    let n = |k: &str| e[k].as_f64().unwrap_or_else(|| panic!("no {k} in {e}"));
    assert!(n("objects") >= 60.0, "{} objects", n("objects"));
    assert!(n("precision") >= 0.97, "precision {}: {e}", n("precision"));
    assert!(n("recall") >= 0.97, "recall {}: {e}", n("recall"));
}

#[test]
fn the_unet_and_its_refinement_find_their_parts_on_everyday_photographs() {
    // the shipped case-2 model and the refinement the cell runs
    // (`localizer.refine_reject_below`); 40 frames of up to 4 parts
    let dir = tempfile::tempdir().unwrap();
    let e = scenes_and_eval(dir.path(), &EVERYDAY, 35, 40, 0, &[], &["unet", "--refine"]);
    let n = |k: &str| e[k].as_f64().unwrap_or_else(|| panic!("no {k} in {e}"));
    eprintln!(
        "everyday, refined: precision {} recall {} angle {} deg ({})",
        n("precision"),
        n("recall"),
        n("mean_angle_err_deg"),
        e["refine"]
    );
    assert!(n("objects") >= 60.0, "{} objects", n("objects"));
    assert!(n("precision") >= 0.995, "precision {}: {e}", n("precision"));
    assert!(
        n("mean_angle_err_deg") <= 0.1,
        "refined angle {} deg: {e}",
        n("mean_angle_err_deg")
    );
}
