//! The two dataset paths a user takes with their own pictures, through the
//! `pickcell` binary: `dataset targets --from-labelme` (photos labelled with
//! labelme points become a dataset with targets) and `dataset generate
//! --backgrounds DIR` (simulated scenes on the user's table pictures).

#![cfg(feature = "sim")]

use std::path::Path;
use std::process::Command;

use pickcell::vision::circles::{ChwView, LocatorParams, locate_circles};
use pickcell::vision::dataset::{Dataset, targets_dir_name};
use pickcell::vision::targets::{ChwImage, TargetCase, TargetSpec};
use serde_json::json;

fn pickcell(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pickcell"))
        .args(args)
        .output()
        .expect("run pickcell")
}

fn ok(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "pickcell failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// A labelme point shape as labelme 5 writes it.
fn point(label: &str, p: [f64; 2], group: Option<i64>) -> serde_json::Value {
    json!({ "label": label, "points": [p], "group_id": group, "description": "",
            "shape_type": "point", "flags": {}, "mask": null })
}

/// Photo pixel coordinates to those of the `size` x `size` dataset image.
fn scaled(p: [f64; 2], from: [f64; 2], size: f64) -> [f64; 2] {
    [
        (p[0] + 0.5) * size / from[0] - 0.5,
        (p[1] + 0.5) * size / from[1] - 0.5,
    ]
}

#[test]
fn labelme_points_are_imported_and_rendered_as_targets() {
    let dir = tempfile::tempdir().expect("tempdir");
    let photos = dir.path().join("photos");
    std::fs::create_dir_all(&photos).expect("mkdir");
    // a 320 x 240 photo: left half one colour, right half another
    let (left, right) = ([200u8, 40, 20], [20u8, 60, 220]);
    let photo = image::RgbImage::from_fn(320, 240, |u, _| {
        image::Rgb(if u < 160 { left } else { right })
    });
    photo.save(photos.join("cell-0.png")).expect("save photo");
    // plastic: grouped points, end on the right; metal-a: no group ids and
    // its end clicked on the LEFT end of the part (a symmetric class, so the
    // label must take the right-hand end, as generated labels do); a
    // rectangle shape is not a point and is ignored
    let plastic = ([100.0, 120.0], [130.0, 110.0]);
    let metal = ([220.0, 80.0], [196.0, 66.0]);
    let lm = json!({
        "version": "5.4.1", "flags": {},
        "shapes": [
            point("plastic", plastic.0, Some(1)),
            point("metal-a:end", metal.1, None),
            point("plastic:end", plastic.1, Some(1)),
            point("metal-a", metal.0, None),
            { "label": "plastic", "points": [[10.0, 10.0], [40.0, 30.0]], "group_id": null,
              "description": "", "shape_type": "rectangle", "flags": {}, "mask": null },
        ],
        "imagePath": "cell-0.png", "imageData": null, "imageHeight": 240, "imageWidth": 320
    });
    std::fs::write(photos.join("cell-0.json"), lm.to_string()).expect("write labelme");

    let ds_dir = dir.path().join("mine");
    let out = pickcell(&[
        "dataset",
        "targets",
        "--dataset",
        s(&ds_dir),
        "--from-labelme",
        s(&photos),
        "--case",
        "2",
        "--size",
        "288",
    ]);
    ok(&out);
    // and the other case from the same labels
    ok(&pickcell(&[
        "dataset",
        "targets",
        "--dataset",
        s(&ds_dir),
        "--case",
        "1",
    ]));

    let ds = Dataset::open(&ds_dir).expect("open imported dataset");
    assert_eq!(ds.index.source, "photos");
    assert_eq!(ds.index.frames.len(), 1);
    let entry = &ds.index.frames[0];
    // the photo, resampled to 288 x 288, the right way round
    let img = ds.image(entry).expect("image");
    assert_eq!((img.width(), img.height()), (288, 288));
    assert_eq!(img.get_pixel(20, 144).0, left);
    assert_eq!(img.get_pixel(268, 144).0, right);

    // the labels: scaled points, the canonical (right-hand) end for metal-a
    let label = ds.label(entry).expect("label");
    assert_eq!(label.objects.len(), 2, "{label:?}");
    let from = [320.0, 240.0];
    let mirror = |c: [f64; 2], e: [f64; 2]| [2.0 * c[0] - e[0], 2.0 * c[1] - e[1]];
    let want = [
        ("plastic", plastic.0, plastic.1),
        ("metal-a", metal.0, mirror(metal.0, metal.1)),
    ];
    for (class, c, e) in want {
        let o = label
            .objects
            .iter()
            .find(|o| o.class == class)
            .unwrap_or_else(|| panic!("{class} missing in {label:?}"));
        let (c, e) = (scaled(c, from, 288.0), scaled(e, from, 288.0));
        for k in 0..2 {
            assert!((o.center_px[k] - c[k]).abs() < 1e-9, "{class}: {o:?}");
            assert!((o.end_px[k] - e[k]).abs() < 1e-9, "{class}: end {o:?}");
        }
        let angle = (c[1] - e[1]).atan2(e[0] - c[0]).to_degrees();
        assert!((o.angle_deg - angle).abs() < 1e-9, "{class}: {o:?}");
        assert!(o.angle_deg > -90.0 && o.angle_deg <= 90.0, "{o:?}");
    }

    // the targets decode back to the labels, both cases
    let colours: Vec<[u8; 3]> = ds.index.classes.iter().map(|c| c.colour).collect();
    for case in [TargetCase::One, TargetCase::Two] {
        let spec = TargetSpec {
            case,
            ..ds.index.target
        };
        assert_eq!(spec.big_radius_px, 6.0);
        let name = Path::new(&entry.image).file_name().expect("image name");
        let t = image::open(ds_dir.join(targets_dir_name(case)).join(name))
            .unwrap_or_else(|e| panic!("{case:?} target: {e}"))
            .to_rgb8();
        assert_eq!((t.width(), t.height()), (288, 288));
        let chw = ChwImage::from_rgb8(&t);
        let view = ChwView {
            width: chw.width,
            height: chw.height,
            data: &chw.data,
        };
        let params = LocatorParams::new(spec, colours.clone(), vec![[2.0, 80.0]; colours.len()]);
        let found = locate_circles(&view, &params).expect("locate");
        assert_eq!(found.len(), 2, "{case:?}: {found:?}");
        for o in &label.objects {
            let k = ds.class_index(&o.class).expect("class");
            let f = found
                .iter()
                .find(|f| f.class == k)
                .unwrap_or_else(|| panic!("{case:?}: {} not found: {found:?}", o.class));
            let err = (f.center_px[0] - o.center_px[0]).hypot(f.center_px[1] - o.center_px[1]);
            assert!(err < 0.15, "{case:?} {}: centre error {err} px", o.class);
            let (_, small) = spec.circles(o.center_px, o.end_px);
            let serr = (f.small_px[0] - small[0]).hypot(f.small_px[1] - small[1]);
            assert!(
                serr < 0.2,
                "{case:?} {}: small circle off by {serr}",
                o.class
            );
        }
    }
}

#[test]
fn labelme_import_errors_name_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let photos = dir.path().join("photos");
    std::fs::create_dir_all(&photos).expect("mkdir");
    image::RgbImage::new(64, 48)
        .save(photos.join("a.png"))
        .expect("save");
    let lm = json!({ "shapes": [point("no-such-part", [5.0, 5.0], None)], "imagePath": "a.png" });
    let file = photos.join("a.json");
    std::fs::write(&file, lm.to_string()).expect("write");
    let out = pickcell(&[
        "dataset",
        "targets",
        "--dataset",
        s(&dir.path().join("ds")),
        "--from-labelme",
        s(&photos),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains(s(&file)) && err.contains("no-such-part"),
        "{err}"
    );
}

/// Fraction of pixels that are clearly magenta (red and blue well above green).
fn magenta_fraction(img: &image::RgbImage) -> f64 {
    let n = img
        .pixels()
        .filter(|p| {
            let [r, g, b] = p.0.map(i32::from);
            r > g + 40 && b > g + 40
        })
        .count();
    n as f64 / f64::from(img.width() * img.height())
}

#[test]
fn generate_with_backgrounds_uses_the_pictures() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bg = dir.path().join("tables");
    std::fs::create_dir_all(&bg).expect("mkdir");
    // a magenta checkerboard: no procedural surface has that colour
    let pic = image::RgbImage::from_fn(64, 48, |u, v| {
        image::Rgb(if (u / 8 + v / 8) % 2 == 0 {
            [230, 30, 220]
        } else {
            [150, 20, 140]
        })
    });
    let pic_path = bg.join("magenta.png");
    pic.save(&pic_path).expect("save picture");
    std::fs::write(bg.join("README.txt"), "not a picture").expect("write");

    let with_pics = dir.path().join("pics");
    let procedural = dir.path().join("proc");
    for (out, extra) in [
        (&with_pics, vec!["--backgrounds", s(&bg)]),
        (&procedural, vec![]),
    ] {
        let mut args = vec![
            "dataset",
            "generate",
            "--out",
            s(out),
            "--count",
            "2",
            "--seed",
            "5",
        ];
        args.extend(extra);
        ok(&pickcell(&args));
    }

    let ds = Dataset::open(&with_pics).expect("open");
    assert_eq!(ds.index.frames.len(), 2);
    assert_eq!(ds.index.backgrounds, vec![pic_path.display().to_string()]);
    let dp = Dataset::open(&procedural).expect("open");
    for (e, ep) in ds.index.frames.iter().zip(&dp.index.frames) {
        let img = ds.image(e).expect("image");
        let pimg = dp.image(ep).expect("image");
        assert_ne!(
            img.as_raw(),
            pimg.as_raw(),
            "same frame with and without pictures"
        );
        // most of the frame is table, so most of it is the picture's colour
        let m = magenta_fraction(&img);
        assert!(m > 0.4, "{}: only {m:.3} of the pixels magenta", e.image);
        assert!(
            magenta_fraction(&pimg) < 0.01,
            "procedural frame is magenta"
        );
        // the objects are the same (same seed), so the labels are too
        assert_eq!(ds.label(e).expect("label"), dp.label(ep).expect("label"));
    }

    // the recorded command makes the same dataset again
    for ds in [&ds, &dp] {
        let cmd = ds
            .index
            .command
            .clone()
            .expect("generate records its command");
        let again = dir.path().join("again");
        let words: Vec<&str> = cmd.split_whitespace().collect();
        assert_eq!(&words[..3], ["pickcell", "dataset", "generate"], "{cmd}");
        assert!(!cmd.contains("--out"), "{cmd}");
        let mut args = words[1..].to_vec();
        args.extend(["--out", s(&again)]);
        ok(&pickcell(&args));
        let re = Dataset::open(&again).expect("open");
        assert_eq!(re.index.command.as_deref(), Some(cmd.as_str()));
        for (a, b) in ds.index.frames.iter().zip(&re.index.frames) {
            assert_eq!(
                ds.image(a).expect("image"),
                re.image(b).expect("image"),
                "{cmd}"
            );
            assert_eq!(ds.label(a).expect("label"), re.label(b).expect("label"));
        }
        std::fs::remove_dir_all(&again).expect("clean");
    }

    // a file that claims to be a picture and is not: one line naming it
    let bad = dir.path().join("bad");
    std::fs::create_dir_all(&bad).expect("mkdir");
    let bad_pic = bad.join("broken.png");
    std::fs::write(&bad_pic, "not a png").expect("write");
    let out = pickcell(&[
        "dataset",
        "generate",
        "--out",
        s(&dir.path().join("never")),
        "--count",
        "1",
        "--seed",
        "1",
        "--backgrounds",
        s(&bad),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains(s(&bad_pic)), "{err}");
}
