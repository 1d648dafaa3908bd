//! Bad input to the vision commands: `locate`, `calibrate camera|table`,
//! `sift-model`, `sim-camera`, `dataset`, `eval`, `bench-unet`.

use std::path::Path;

use super::Case;

/// OpenCV's sample pictures (Debian's opencv-doc), as the vision tests use.
const BOX: &str = "/usr/share/doc/opencv-doc/examples/data/box.png";

/// A PNG signature and IHDR chunk saying `w` x `h`, and no pixels: the
/// size guard must refuse it from the header (decoding would fail anyway,
/// with another message).
fn png_header(w: u32, h: u32) -> Vec<u8> {
    let mut v = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
    v.extend(w.to_be_bytes());
    v.extend(h.to_be_bytes());
    v.extend([8, 2, 0, 0, 0, 0, 0, 0, 0]);
    v
}

fn big_png(tmp: &Path) {
    std::fs::write(tmp.join("big.png"), png_header(10_000, 10_000)).unwrap();
}

fn big_jpeg(tmp: &Path) {
    // SOI, an APP0 segment, then a baseline frame header of 20000 x 20000
    let mut j = vec![0xFF, 0xD8, 0xFF, 0xE0, 0, 4, 1, 2, 0xFF, 0xC0, 0, 11, 8];
    j.extend(20_000u16.to_be_bytes());
    j.extend(20_000u16.to_be_bytes());
    j.extend([3, 1, 0x22, 0]);
    std::fs::write(tmp.join("big.jpg"), j).unwrap();
}

fn big_background(tmp: &Path) {
    std::fs::create_dir_all(tmp.join("bg")).unwrap();
    std::fs::write(tmp.join("bg/wood.png"), png_header(12_000, 9_000)).unwrap();
}

fn big_labelme(tmp: &Path) {
    let lm = tmp.join("lm");
    std::fs::create_dir_all(&lm).unwrap();
    std::fs::write(lm.join("big.png"), png_header(10_000, 10_000)).unwrap();
    std::fs::write(
        lm.join("big.json"),
        r#"{"shapes": [], "imagePath": "big.png"}"#,
    )
    .unwrap();
}

/// A folder of three pictures, the middle one not a picture.
fn pictures_one_bad(tmp: &Path) {
    let d = tmp.join("pics");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::copy(BOX, d.join("a.png")).unwrap();
    std::fs::write(d.join("b.png"), "this is not a picture").unwrap();
    std::fs::copy(BOX, d.join("c.png")).unwrap();
}

/// A folder of two good pictures and one too large.
fn pictures_one_big(tmp: &Path) {
    let d = tmp.join("pics");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::copy(BOX, d.join("a.png")).unwrap();
    std::fs::write(d.join("b.png"), png_header(10_000, 10_000)).unwrap();
    std::fs::copy(BOX, d.join("c.png")).unwrap();
}

fn text_file(tmp: &Path) {
    std::fs::write(tmp.join("notes.png"), "not a picture at all").unwrap();
}

fn cut_png(tmp: &Path) {
    std::fs::write(tmp.join("cut.png"), &png_header(640, 480)[..14]).unwrap();
}

fn empty_png(tmp: &Path) {
    std::fs::write(tmp.join("empty.png"), b"").unwrap();
}

fn zero_png(tmp: &Path) {
    std::fs::write(tmp.join("zero.png"), png_header(0, 480)).unwrap();
}

/// A calibration already made, which a second run must not overwrite.
fn existing_calibrations(tmp: &Path) {
    std::fs::write(tmp.join("camera.toml"), "# an earlier session's camera\n").unwrap();
    std::fs::write(tmp.join("table.toml"), "# an earlier session's table\n").unwrap();
}

fn empty_dir(tmp: &Path) {
    std::fs::create_dir_all(tmp.join("bg")).unwrap();
}

fn bad_points(tmp: &Path) {
    std::fs::write(tmp.join("points.txt"), "100 200 3\n").unwrap();
}

/// A cell file whose ONNX Runtime library is not there.
fn no_onnxruntime(tmp: &Path) {
    let text = pickcell::config::DEFAULT_CELL_TOML.replace(
        "onnxruntime = \"../third_party/onnxruntime/libonnxruntime.so\"",
        &format!(
            "onnxruntime = \"{}\"",
            tmp.join("none/libonnxruntime.so").display()
        ),
    );
    assert!(
        text.contains("none/libonnxruntime.so"),
        "the cell names the library"
    );
    // the file's other paths are taken from its folder: point them back at
    // the shipped calibration and models
    let text = text.replace("\"../", &format!("\"{}/", env!("CARGO_MANIFEST_DIR")));
    std::fs::write(tmp.join("cell.toml"), text).unwrap();
}

pub fn cases() -> Vec<Case> {
    vec![
        // --- pictures: missing, not pictures, too large (issue 15 item 7)
        Case::new(
            "locate a missing picture",
            &["locate", "{tmp}/none.png"],
            1,
            "none.png",
        ),
        Case::new(
            "locate a 10000x10000 PNG is refused from its header",
            &["locate", "{tmp}/big.png"],
            1,
            "10000x10000 px (100.0 megapixels) is too large",
        )
        .setup(big_png),
        Case::new(
            "locate a 20000x20000 JPEG is refused from its header",
            &["locate", "--json", "{tmp}/big.jpg"],
            1,
            "20000x20000 px (400.0 megapixels) is too large",
        )
        .setup(big_jpeg),
        Case::new(
            "locate with --annotate on a too-large picture writes nothing",
            &["locate", "--annotate", "{tmp}/ann.png", "{tmp}/big.png"],
            1,
            "at most 40 megapixels",
        )
        .untouched(&["ann.png"])
        .setup(big_png),
        Case::new(
            "locate a text file named .png",
            &["locate", "{tmp}/notes.png"],
            1,
            "notes.png: not a picture pickcell reads",
        )
        .setup(text_file),
        Case::new(
            "locate a PNG cut short in its header",
            &["locate", "{tmp}/cut.png"],
            1,
            "cut.png: not a readable picture: its header is cut short",
        )
        .setup(cut_png),
        Case::new(
            "locate an empty file",
            &["locate", "{tmp}/empty.png"],
            1,
            "empty.png: not a picture pickcell reads",
        )
        .setup(empty_png),
        Case::new(
            "locate a PNG of no pixels",
            &["locate", "{tmp}/zero.png"],
            1,
            "0x480 px: no pixels",
        )
        .setup(zero_png),
        Case::new(
            "calibrate camera on a too-large picture",
            &[
                "calibrate",
                "camera",
                "--images",
                "{tmp}/big.png",
                "--out",
                "{tmp}/camera.toml",
            ],
            1,
            "is too large",
        )
        .untouched(&["camera.toml"])
        .setup(big_png),
        Case::new(
            "calibrate table on a too-large picture",
            &[
                "calibrate",
                "table",
                "--image",
                "{tmp}/big.jpg",
                "--board",
                "9x6",
                "--camera",
                "calibration/camera.toml",
                "--out",
                "{tmp}/table.toml",
            ],
            1,
            "big.jpg: 20000x20000 px",
        )
        .untouched(&["table.toml"])
        .setup(big_jpeg),
        Case::new(
            "sift-model from a too-large picture",
            &[
                "sift-model",
                "--class",
                "battery",
                "--image",
                "{tmp}/big.png",
                "--rect",
                "0,0,100,80",
                "--out",
                "{tmp}/models",
            ],
            1,
            "big.png: 10000x10000 px",
        )
        .untouched(&["models/battery.png"])
        .setup(big_png),
        Case::new(
            "sim-camera scene on a too-large surface picture",
            &[
                "sim-camera",
                "scene",
                "--surface",
                "{tmp}/big.png",
                "--out",
                "{tmp}/scene.png",
            ],
            1,
            "big.png: 10000x10000 px",
        )
        .untouched(&["scene.png"])
        .setup(big_png),
        Case::new(
            "dataset generate with a too-large background",
            &[
                "dataset",
                "generate",
                "--out",
                "{tmp}/ds",
                "--count",
                "2",
                "--seed",
                "1",
                "--backgrounds",
                "{tmp}/bg",
            ],
            1,
            "wood.png: 12000x9000 px",
        )
        .untouched(&["ds/dataset.json"])
        .setup(big_background),
        Case::new(
            "dataset targets importing a too-large labelme photo",
            &[
                "dataset",
                "targets",
                "--dataset",
                "{tmp}/ds",
                "--from-labelme",
                "{tmp}/lm",
            ],
            1,
            "big.png: 10000x10000 px",
        )
        .untouched(&["ds/dataset.json"])
        .setup(big_labelme),
        // --- locate DIR goes on past a bad picture (item 10)
        Case::new(
            "locate a folder with one unreadable picture reports it and goes on",
            &["locate", "{tmp}/pics"],
            1,
            "1 of 3 pictures could not be read",
        )
        .setup(pictures_one_bad),
        Case::new(
            "locate a folder names the unreadable picture and why",
            &["locate", "{tmp}/pics"],
            1,
            "b.png: not a picture pickcell reads",
        )
        .setup(pictures_one_bad),
        Case::new(
            "locate --json a folder with one too-large picture: an error line for it",
            &["locate", "--json", "{tmp}/pics"],
            1,
            "\"image\":\"",
        )
        .setup(pictures_one_big),
        Case::new(
            "locate --annotate a folder: the pictures after the bad one are still annotated",
            &["locate", "--annotate", "{tmp}/ann.png", "{tmp}/pics"],
            1,
            "c.png: 0 found",
        )
        .setup(pictures_one_big),
        // --- locate options (item 8)
        Case::new(
            "locate --model with an empty class",
            &["locate", "--model", "=/tmp/x.png", BOX],
            1,
            "no class before `=`",
        ),
        Case::new(
            "locate --model with an unknown class names the known ones",
            &["locate", "--model", "nosuchclass=/tmp/x.png", BOX],
            1,
            "`nosuchclass` is not a class of config/cell.toml (embedded default) (classes: aluminium, plastic",
        ),
        Case::new(
            "locate --model with a class given twice",
            &[
                "locate",
                "--model",
                "battery=/usr/share/doc/opencv-doc/examples/data/box.png",
                "--model",
                "battery=/usr/share/doc/opencv-doc/examples/data/box.png",
                BOX,
            ],
            1,
            "class `battery` is given twice",
        ),
        Case::new(
            "locate --model without =",
            &["locate", "--model", "battery", BOX],
            1,
            "expected CLASS=PNG",
        ),
        Case::new(
            "locate --model with no picture after =",
            &["locate", "--model", "battery=", BOX],
            1,
            "no picture after `=`",
        ),
        Case::new(
            "locate --model with a missing snapshot",
            &["locate", "--model", "battery={tmp}/none.png", BOX],
            1,
            "none.png",
        ),
        Case::new(
            "locate with an unknown localizer",
            &["locate", "--localizer", "yolo", BOX],
            2,
            "[possible values: sift, unet]",
        ),
        Case::new(
            "locate --localizer unet with a SIFT option",
            &["locate", "--localizer", "unet", "--ratio", "0.7", BOX],
            1,
            "they do not go with --localizer unet",
        ),
        Case::new(
            "locate --no-refine with SIFT",
            &["locate", "--no-refine", BOX],
            1,
            "--no-refine is a U-Net setting",
        ),
        Case::new(
            "locate --ratio negative",
            &["locate", "--ratio", "-0.5", BOX],
            2,
            "invalid value '-0.5' for '--ratio <RATIO>': must be more than 0 and at most 1",
        ),
        Case::new(
            "locate --ratio above 1",
            &["locate", "--ratio", "1.5", BOX],
            2,
            "must be more than 0 and at most 1, got 1.5",
        ),
        Case::new(
            "locate --min-inliers negative",
            &["locate", "--min-inliers", "-3", BOX],
            2,
            "a count cannot be negative, got -3",
        ),
        Case::new(
            "locate --min-inliers below a homography's four",
            &["locate", "--min-inliers", "2", BOX],
            2,
            "must be at least 4 (a homography needs four points)",
        ),
        Case::new(
            "locate a glob that names nothing",
            &["locate", "{tmp}/*.png"],
            1,
            "no images found",
        ),
        Case::new(
            "locate a bad glob",
            &["locate", "{tmp}/[.png"],
            1,
            "bad glob",
        ),
        Case::new(
            "locate --localizer unet without the ONNX Runtime library",
            &[
                "--config",
                "{tmp}/cell.toml",
                "locate",
                "--localizer",
                "unet",
                BOX,
            ],
            1,
            "ORT_DYLIB_PATH",
        )
        .setup(no_onnxruntime),
        Case::new(
            "a missing ONNX Runtime says how to install it",
            &[
                "--config",
                "{tmp}/cell.toml",
                "locate",
                "--localizer",
                "unet",
                BOX,
            ],
            1,
            "scripts/setup.sh",
        )
        .setup(no_onnxruntime),
        // --- calibrate camera | table
        Case::new(
            "calibrate camera --square-mm negative",
            &[
                "calibrate",
                "camera",
                "--images",
                "{tmp}/*.png",
                "--square-mm",
                "-5",
                "--out",
                "{tmp}/camera.toml",
            ],
            2,
            "invalid value '-5' for '--square-mm <SQUARE_MM>': must be more than 0",
        )
        .untouched(&["camera.toml"]),
        Case::new(
            "calibrate camera --square-mm nan",
            &[
                "calibrate",
                "camera",
                "--images",
                "{tmp}/*.png",
                "--square-mm",
                "nan",
                "--out",
                "{tmp}/camera.toml",
            ],
            2,
            "`nan` is not a finite number",
        )
        .untouched(&["camera.toml"]),
        Case::new(
            "calibrate camera with a board of one number",
            &[
                "calibrate",
                "camera",
                "--images",
                BOX,
                "--board",
                "9",
                "--out",
                "{tmp}/camera.toml",
            ],
            1,
            "expected COLSxROWS such as 9x6",
        )
        .untouched(&["camera.toml"]),
        Case::new(
            "calibrate camera with a board too small",
            &[
                "calibrate",
                "camera",
                "--images",
                BOX,
                "--board",
                "0x6",
                "--out",
                "{tmp}/camera.toml",
            ],
            1,
            "at least 3x3 inner corners",
        )
        .untouched(&["camera.toml"]),
        Case::new(
            "calibrate camera on pictures that are not there",
            &[
                "calibrate",
                "camera",
                "--images",
                "{tmp}/boards/*.png",
                "--out",
                "{tmp}/camera.toml",
            ],
            1,
            "no images found",
        )
        .untouched(&["camera.toml"]),
        Case::new(
            "calibrate camera keeps an existing calibration without --force",
            &[
                "calibrate",
                "camera",
                "--images",
                BOX,
                "--out",
                "{tmp}/camera.toml",
            ],
            1,
            "camera.toml: a camera calibration is already there and is kept; pass --force",
        )
        .untouched(&["camera.toml"])
        .setup(existing_calibrations),
        Case::new(
            "calibrate table keeps an existing calibration without --force",
            &[
                "calibrate",
                "table",
                "--image",
                BOX,
                "--board",
                "9x6",
                "--camera",
                "calibration/camera.toml",
                "--out",
                "{tmp}/table.toml",
            ],
            1,
            "table.toml: a table calibration is already there and is kept; pass --force",
        )
        .untouched(&["table.toml"])
        .setup(existing_calibrations),
        Case::new(
            "calibrate table with a missing camera calibration: no stray key",
            &[
                "calibrate",
                "table",
                "--image",
                BOX,
                "--board",
                "9x6",
                "--camera",
                "{tmp}/none.toml",
                "--out",
                "{tmp}/table.toml",
            ],
            1,
            "none.toml: cannot read: No such file",
        )
        .untouched(&["table.toml"]),
        Case::new(
            "calibrate table with neither a board nor points",
            &[
                "calibrate",
                "table",
                "--image",
                BOX,
                "--camera",
                "calibration/camera.toml",
                "--out",
                "{tmp}/table.toml",
            ],
            1,
            "give either --board COLSxROWS",
        )
        .untouched(&["table.toml"]),
        Case::new(
            "calibrate table with a bad points line",
            &[
                "calibrate",
                "table",
                "--image",
                BOX,
                "--points",
                "{tmp}/points.txt",
                "--camera",
                "calibration/camera.toml",
                "--out",
                "{tmp}/table.toml",
            ],
            1,
            "points.txt: line 1: expected `u_px v_px x_cm y_cm`",
        )
        .untouched(&["table.toml"])
        .setup(bad_points),
        Case::new(
            "calibrate table --origin-cm of one number",
            &[
                "calibrate",
                "table",
                "--image",
                BOX,
                "--board",
                "9x6",
                "--origin-cm",
                "7",
                "--out",
                "{tmp}/table.toml",
            ],
            2,
            "expected X,Y, got `7`",
        )
        .untouched(&["table.toml"]),
        Case::new(
            "calibrate table --origin-cm negative and nan",
            &[
                "calibrate",
                "table",
                "--image",
                BOX,
                "--board",
                "9x6",
                "--origin-cm",
                "-3,nan",
                "--out",
                "{tmp}/table.toml",
            ],
            2,
            "`nan` is not a finite number",
        )
        .untouched(&["table.toml"]),
        Case::new(
            "calibrate table --board-angle-deg -inf",
            &[
                "calibrate",
                "table",
                "--image",
                BOX,
                "--board",
                "9x6",
                "--board-angle-deg",
                "-inf",
                "--out",
                "{tmp}/table.toml",
            ],
            2,
            "invalid value '-inf' for '--board-angle-deg <BOARD_ANGLE_DEG>'",
        )
        .untouched(&["table.toml"]),
        // --- sift-model
        Case::new(
            "sift-model --rect of three numbers",
            &[
                "sift-model",
                "--class",
                "battery",
                "--image",
                BOX,
                "--rect",
                "1,2,3",
                "--out",
                "{tmp}/models",
            ],
            1,
            "expected X,Y,W,H with positive W,H",
        )
        .untouched(&["models/battery.png"]),
        Case::new(
            "sift-model --rect starting left of the picture",
            &[
                "sift-model",
                "--class",
                "battery",
                "--image",
                BOX,
                "--rect",
                "-5,0,10,10",
                "--out",
                "{tmp}/models",
            ],
            1,
            "-5,0,10,10 is not inside the 324x223 picture",
        )
        .untouched(&["models/battery.png"]),
        Case::new(
            "sift-model --rect far past the picture",
            &[
                "sift-model",
                "--class",
                "battery",
                "--image",
                BOX,
                "--rect",
                "2000000000,0,2000000000,10",
                "--out",
                "{tmp}/models",
            ],
            1,
            "is not inside the 324x223 picture",
        )
        .untouched(&["models/battery.png"]),
        Case::new(
            "sift-model --image without --rect",
            &[
                "sift-model",
                "--class",
                "battery",
                "--image",
                BOX,
                "--out",
                "{tmp}/models",
            ],
            1,
            "--image needs --rect X,Y,W,H",
        )
        .untouched(&["models/battery.png"]),
        Case::new(
            "sift-model without a class",
            &["sift-model", "--out", "{tmp}/models"],
            1,
            "name a class with --class NAME",
        ),
        Case::new(
            "sift-model of an unknown class",
            &["sift-model", "--class", "nosuch", "--out", "{tmp}/models"],
            1,
            "--class `nosuch`: not a class of",
        )
        .untouched(&["models/nosuch.png"]),
        Case::new(
            "sift-model --table-angle-deg without --image",
            &[
                "sift-model",
                "--class",
                "battery",
                "--table-angle-deg",
                "0",
                "--out",
                "{tmp}/models",
            ],
            1,
            "--table-angle-deg goes with --image",
        )
        .untouched(&["models/battery.png"]),
        Case::new(
            "sift-model --table-angle-deg nan",
            &[
                "sift-model",
                "--class",
                "battery",
                "--image",
                BOX,
                "--rect",
                "0,0,10,10",
                "--table-angle-deg",
                "nan",
                "--out",
                "{tmp}/models",
            ],
            2,
            "invalid value 'nan' for '--table-angle-deg <TABLE_ANGLE_DEG>'",
        )
        .untouched(&["models/battery.png"]),
        // --- sim-camera
        Case::new(
            "sim-camera scene --noise negative",
            &[
                "sim-camera",
                "scene",
                "--noise",
                "-1",
                "--out",
                "{tmp}/s.png",
            ],
            2,
            "invalid value '-1' for '--noise <NOISE>': cannot be negative",
        )
        .untouched(&["s.png"]),
        Case::new(
            "sim-camera scene --objects negative",
            &[
                "sim-camera",
                "scene",
                "--objects",
                "-2",
                "--out",
                "{tmp}/s.png",
            ],
            2,
            "a count cannot be negative, got -2",
        )
        .untouched(&["s.png"]),
        Case::new(
            "sim-camera boards --count 0",
            &["sim-camera", "boards", "--count", "0", "--out", "{tmp}/b"],
            2,
            "invalid value '0' for '--count <COUNT>': must be at least 1",
        )
        .untouched(&["b"]),
        Case::new(
            "sim-camera table-board --square-mm negative",
            &[
                "sim-camera",
                "table-board",
                "--square-mm",
                "-20",
                "--out",
                "{tmp}/t.png",
            ],
            2,
            "must be more than 0, got -20",
        )
        .untouched(&["t.png"]),
        Case::new(
            "sim-camera scene --seed negative",
            &[
                "sim-camera",
                "scene",
                "--seed",
                "-1",
                "--out",
                "{tmp}/s.png",
            ],
            2,
            "a seed is 0 or more, got -1",
        )
        .untouched(&["s.png"]),
        Case::new(
            "sim-camera scene on an unknown surface",
            &[
                "sim-camera",
                "scene",
                "--surface",
                "marble",
                "--out",
                "{tmp}/s.png",
            ],
            1,
            "--surface `marble`: not a surface name",
        )
        .untouched(&["s.png"]),
        // --- dataset, eval, bench-unet
        Case::new(
            "dataset generate --count negative",
            &[
                "dataset", "generate", "--out", "{tmp}/ds", "--count", "-1", "--seed", "1",
            ],
            2,
            "invalid value '-1' for '--count <COUNT>': a count cannot be negative",
        )
        .untouched(&["ds"]),
        Case::new(
            "dataset generate --size 0",
            &[
                "dataset", "generate", "--out", "{tmp}/ds", "--count", "1", "--seed", "1",
                "--size", "0",
            ],
            2,
            "must be within [1, 16384] px, got 0",
        )
        .untouched(&["ds"]),
        Case::new(
            "dataset generate --vary with --arm",
            &[
                "dataset", "generate", "--out", "{tmp}/ds", "--count", "1", "--seed", "1",
                "--vary", "--arm",
            ],
            2,
            "the argument '--vary' cannot be used with '--arm'",
        )
        .untouched(&["ds"]),
        Case::new(
            "dataset generate --case 3",
            &[
                "dataset", "generate", "--out", "{tmp}/ds", "--count", "1", "--seed", "1",
                "--case", "3",
            ],
            2,
            "3 is not in 1..=2",
        )
        .untouched(&["ds"]),
        Case::new(
            "dataset generate --case negative",
            &[
                "dataset", "generate", "--out", "{tmp}/ds", "--count", "1", "--seed", "1",
                "--case", "-1",
            ],
            2,
            "invalid value '-1' for '--case <CASE>'",
        )
        .untouched(&["ds"]),
        Case::new(
            "dataset generate --end-fraction above 1",
            &[
                "dataset",
                "generate",
                "--out",
                "{tmp}/ds",
                "--count",
                "1",
                "--seed",
                "1",
                "--end-fraction",
                "2",
            ],
            2,
            "must be more than 0 and at most 1, got 2",
        )
        .untouched(&["ds"]),
        Case::new(
            "dataset generate --big-radius negative",
            &[
                "dataset",
                "generate",
                "--out",
                "{tmp}/ds",
                "--count",
                "1",
                "--seed",
                "1",
                "--big-radius",
                "-6",
            ],
            2,
            "invalid value '-6' for '--big-radius <BIG_RADIUS>': must be more than 0",
        )
        .untouched(&["ds"]),
        Case::new(
            "dataset generate of an unknown class",
            &[
                "dataset",
                "generate",
                "--out",
                "{tmp}/ds",
                "--count",
                "1",
                "--seed",
                "1",
                "--classes",
                "nosuch",
            ],
            1,
            "--classes: `nosuch` is not a class of",
        )
        .untouched(&["ds"]),
        Case::new(
            "dataset generate on an unknown surface",
            &[
                "dataset",
                "generate",
                "--out",
                "{tmp}/ds",
                "--count",
                "1",
                "--seed",
                "1",
                "--surfaces",
                "marble",
            ],
            1,
            "--surfaces: unknown surface `marble`",
        )
        .untouched(&["ds"]),
        Case::new(
            "dataset generate with an empty backgrounds folder",
            &[
                "dataset",
                "generate",
                "--out",
                "{tmp}/ds",
                "--count",
                "1",
                "--seed",
                "1",
                "--backgrounds",
                "{tmp}/bg",
            ],
            1,
            "no .png or .jpg pictures",
        )
        .untouched(&["ds"])
        .setup(empty_dir),
        Case::new(
            "dataset targets --circles with a fraction above 1",
            &[
                "dataset",
                "targets",
                "--dataset",
                "{tmp}/ds",
                "--from-labelme",
                "{tmp}/lm",
                "--circles",
                "6",
                "3.5",
                "1.5",
            ],
            1,
            "--circles: FRACTION 1.5 must be at most 1",
        )
        .untouched(&["ds"])
        .setup(big_labelme),
        Case::new(
            "dataset targets --circles negative",
            &[
                "dataset",
                "targets",
                "--dataset",
                "{tmp}/ds",
                "--circles",
                "-6",
                "3.5",
                "0.6",
            ],
            2,
            "invalid value '-6' for '--circles <BIG> <SMALL> <FRACTION>': must be more than 0",
        )
        .untouched(&["ds"]),
        Case::new(
            "eval on a folder without a dataset",
            &["eval", "--dataset", "{tmp}/none"],
            1,
            "none/dataset.json",
        ),
        Case::new(
            "eval --limit negative",
            &["eval", "--dataset", "{tmp}/none", "--limit", "-1"],
            2,
            "invalid value '-1' for '--limit <LIMIT>': a count cannot be negative",
        ),
        Case::new(
            "bench-unet --frames negative",
            &["bench-unet", "--dataset", "{tmp}/none", "--frames", "-5"],
            2,
            "invalid value '-5' for '--frames <FRAMES>': a count cannot be negative",
        ),
    ]
}
