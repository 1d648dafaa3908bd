//! U-Net datasets on disk: the label format, the dataset index, target
//! rendering from labels, and the import of labelme point annotations.
//!
//! A dataset folder (made by `pickcell dataset generate` from the simulated
//! camera, or by `pickcell dataset targets --from-labelme` from real photos):
//!
//! ```text
//! DIR/dataset.json            index: format, size, classes, target geometry, frames
//! DIR/images/000000.png       the camera image, resized to size x size (RGB)
//! DIR/labels/000000.json      its objects (see FrameLabel)
//! DIR/targets-case1/000000.png  the schematic target images, one folder per case
//! DIR/targets-case2/000000.png
//! ```
//!
//! Label coordinates are pixels of the stored image (u right, v down, pixel
//! centres at integers); `angle_deg` follows `vision`'s convention,
//! `atan2(-dv, du)` of the direction centre -> end. For a class that looks the
//! same after a half turn (symmetry 180 degrees) the end is chosen so that the
//! angle lies in (-90, 90]: the network cannot know which end is which, so
//! the label does not ask it to.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::config::CellConfig;
use crate::vision::VisionError;
use crate::vision::targets::{TargetCase, TargetObject, TargetSpec, render_target};
pub use crate::vision::{canonical_end, label_angle_deg};

/// The `format` value of a dataset index.
pub const DATASET_FORMAT: &str = "pickcell-unet-dataset/1";

/// Errors reading or writing a dataset; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error("{path}: invalid JSON: {reason}")]
    Json { path: PathBuf, reason: String },
    #[error("{path}: format `{found}`, expected `{DATASET_FORMAT}`")]
    Format { path: PathBuf, found: String },
    #[error("{path}: class `{class}` is not one of the dataset's classes ({known})")]
    UnknownClass {
        path: PathBuf,
        class: String,
        known: String,
    },
    #[error("{path}: {reason}")]
    Labelme { path: PathBuf, reason: String },
    #[error("{path}: image: {reason}")]
    Image { path: PathBuf, reason: String },
    #[error("simulated camera: {reason}")]
    Render { reason: String },
}

pub(crate) fn io_err(path: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::Io {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// One labelled object, in pixels of the stored image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelObject {
    /// class name (one of the dataset's classes)
    pub class: String,
    /// object centre (px)
    pub center_px: [f64; 2],
    /// end point of the long axis the angle points to (px)
    pub end_px: [f64; 2],
    /// `atan2(-dv, du)` of centre -> end (degrees)
    pub angle_deg: f64,
    /// share of the part's top the camera sees (0..1), where known: scenes
    /// with parts covering each other or covered by clutter; absent: all
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub visible: Option<f64>,
}

/// The label file of one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameLabel {
    /// image path relative to the dataset folder
    pub image: String,
    pub width: u32,
    pub height: u32,
    pub objects: Vec<LabelObject>,
}

/// A class of a dataset: its name, target colour and symmetry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetClass {
    pub name: String,
    /// RGB 0..=255
    pub colour: [u8; 3],
    /// the class looks the same after this rotation (degrees)
    pub symmetry_deg: f64,
}

/// One frame in the index.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameEntry {
    /// image path relative to the dataset folder
    pub image: String,
    /// label path relative to the dataset folder
    pub label: String,
    /// the full-resolution camera frame (BGR PNG) the image was resampled
    /// from, when kept (`--keep-frames`; the SIFT evaluation uses it)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<String>,
}

/// `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetIndex {
    pub format: String,
    /// "sim" (simulated camera) or "photos" (imported)
    pub source: String,
    /// images are `size` x `size` px
    pub size: u32,
    /// the generator's seed (sim)
    #[serde(default)]
    pub seed: Option<u64>,
    /// the background surfaces used (sim), for keeping test sets apart
    #[serde(default)]
    pub backgrounds: Vec<String>,
    pub classes: Vec<DatasetClass>,
    /// target circle geometry (its `case` is the one rendered first)
    pub target: TargetSpec,
    pub frames: Vec<FrameEntry>,
    /// the `pickcell dataset generate` command that makes this dataset again
    /// (all options spelt out, without `--out`), for recording a model's
    /// training data without a machine-local path (sim; absent in older
    /// datasets and for imported photos)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command: Option<String>,
}

/// A dataset folder with its index loaded.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub index: DatasetIndex,
}

/// Name of the target folder of a case.
pub fn targets_dir_name(case: TargetCase) -> String {
    format!("targets-case{}", case.number())
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    serde_json::from_str(&text).map_err(|e| DatasetError::Json {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Write JSON (pretty) to `path`, creating its folder.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), DatasetError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| io_err(parent, e))?;
    }
    let text = serde_json::to_string_pretty(value).map_err(|e| DatasetError::Json {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    std::fs::write(path, text + "\n").map_err(|e| io_err(path, e))
}

impl Dataset {
    /// Open a dataset folder (reads `dataset.json`).
    pub fn open(dir: &Path) -> Result<Dataset, DatasetError> {
        let path = dir.join("dataset.json");
        let index: DatasetIndex = read_json(&path)?;
        if index.format != DATASET_FORMAT {
            return Err(DatasetError::Format {
                path,
                found: index.format,
            });
        }
        Ok(Dataset {
            dir: dir.to_path_buf(),
            index,
        })
    }

    /// The label of frame `i`, with its classes checked against the index.
    pub fn label(&self, entry: &FrameEntry) -> Result<FrameLabel, DatasetError> {
        let path = self.dir.join(&entry.label);
        let label: FrameLabel = read_json(&path)?;
        for o in &label.objects {
            if self.class_index(&o.class).is_none() {
                return Err(DatasetError::UnknownClass {
                    path,
                    class: o.class.clone(),
                    known: self.class_names().join(", "),
                });
            }
        }
        Ok(label)
    }

    /// Index of a class by name.
    pub fn class_index(&self, name: &str) -> Option<usize> {
        self.index.classes.iter().position(|c| c.name == name)
    }

    pub fn class_names(&self) -> Vec<String> {
        self.index.classes.iter().map(|c| c.name.clone()).collect()
    }

    /// Read frame `entry`'s image as 8-bit RGB.
    pub fn image(&self, entry: &FrameEntry) -> Result<image::RgbImage, DatasetError> {
        let path = self.dir.join(&entry.image);
        crate::vision::source::read_rgb(&path).map_err(|e| match e {
            VisionError::Image { path, reason } => DatasetError::Image { path, reason },
            other => DatasetError::Image {
                path: path.clone(),
                reason: other.to_string(),
            },
        })
    }

    /// Render the target images of `case` for every frame into
    /// `DIR/targets-case<N>/`. Returns how many were written.
    pub fn render_targets(&self, case: TargetCase) -> Result<usize, DatasetError> {
        let spec = TargetSpec {
            case,
            ..self.index.target
        };
        let colours: Vec<[u8; 3]> = self.index.classes.iter().map(|c| c.colour).collect();
        let out = self.dir.join(targets_dir_name(case));
        std::fs::create_dir_all(&out).map_err(|e| io_err(&out, e))?;
        for entry in &self.index.frames {
            let label = self.label(entry)?;
            let img = render_label(&label, &spec, self, &colours);
            let name = Path::new(&entry.image)
                .file_name()
                .map(PathBuf::from)
                .unwrap_or_else(|| PathBuf::from("frame.png"));
            let path = out.join(name);
            img.to_rgb8().save(&path).map_err(|e| DatasetError::Image {
                path: path.clone(),
                reason: e.to_string(),
            })?;
        }
        Ok(self.index.frames.len())
    }
}

fn render_label(
    label: &FrameLabel,
    spec: &TargetSpec,
    ds: &Dataset,
    colours: &[[u8; 3]],
) -> crate::vision::targets::ChwImage {
    let objs: Vec<TargetObject> = label
        .objects
        .iter()
        .filter_map(|o| {
            Some(TargetObject {
                class: ds.class_index(&o.class)?,
                center_px: o.center_px,
                end_px: o.end_px,
            })
        })
        .collect();
    render_target(
        label.width as usize,
        label.height as usize,
        spec,
        colours,
        &objs,
    )
}

/// A labelme file (only the fields the import uses).
#[derive(Debug, Deserialize)]
struct Labelme {
    shapes: Vec<LabelmeShape>,
    #[serde(rename = "imagePath")]
    image_path: String,
}

#[derive(Debug, Deserialize)]
struct LabelmeShape {
    label: String,
    points: Vec<[f64; 2]>,
    #[serde(default)]
    group_id: Option<i64>,
    #[serde(default)]
    shape_type: Option<String>,
}

/// Objects from labelme point annotations, in the pixels of the annotated
/// image. Convention (docs/unet.md): per object two points, labelled
/// `<class>` (its centre) and `<class>:end` (the end of its long axis);
/// points of one object share a `group_id`, or, without group ids, each
/// centre takes the nearest unused end of its class. For a class that looks
/// the same after a half turn the end is made canonical (angle in (-90, 90],
/// [`canonical_end`]), whichever end was clicked. Centres without an end
/// are an error naming the file and the class.
pub fn labelme_objects(
    path: &Path,
    classes: &[DatasetClass],
) -> Result<(String, Vec<LabelObject>), DatasetError> {
    let lm: Labelme = read_json(path)?;
    let known = || {
        classes
            .iter()
            .map(|c| c.name.clone())
            .collect::<Vec<_>>()
            .join(", ")
    };
    struct Pt {
        class: String,
        end: bool,
        group: Option<i64>,
        p: [f64; 2],
    }
    let mut pts = Vec::new();
    for s in &lm.shapes {
        if s.shape_type.as_deref().is_some_and(|t| t != "point") {
            continue;
        }
        let Some(&p) = s.points.first() else {
            continue;
        };
        let (class, end) = match s.label.strip_suffix(":end") {
            Some(c) => (c.to_string(), true),
            None => (s.label.clone(), false),
        };
        if !classes.iter().any(|c| c.name == class) {
            return Err(DatasetError::UnknownClass {
                path: path.to_path_buf(),
                class,
                known: known(),
            });
        }
        pts.push(Pt {
            class,
            end,
            group: s.group_id,
            p,
        });
    }
    let mut used = vec![false; pts.len()];
    let mut objects = Vec::new();
    for (i, c) in pts.iter().enumerate().filter(|(_, p)| !p.end) {
        let mut best: Option<(f64, usize)> = None;
        for (j, e) in pts.iter().enumerate() {
            if !e.end || used[j] || e.class != c.class {
                continue;
            }
            if c.group.is_some() && e.group != c.group {
                continue;
            }
            let d = (e.p[0] - c.p[0]).hypot(e.p[1] - c.p[1]);
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, j));
            }
        }
        let Some((_, j)) = best else {
            return Err(DatasetError::Labelme {
                path: path.to_path_buf(),
                reason: format!(
                    "point {i} `{}` at ({:.1}, {:.1}) has no `{}:end` point",
                    c.class, c.p[0], c.p[1], c.class
                ),
            });
        };
        used[j] = true;
        // a symmetric part may be labelled at either end: take the one
        // generated labels use, so that photos and simulated frames agree
        let e = pts[j].p;
        let other = [2.0 * c.p[0] - e[0], 2.0 * c.p[1] - e[1]];
        let symmetry = classes
            .iter()
            .find(|k| k.name == c.class)
            .map_or(360.0, |k| k.symmetry_deg);
        let end_px = canonical_end(symmetry, e, other);
        objects.push(LabelObject {
            class: c.class.clone(),
            center_px: c.p,
            end_px,
            angle_deg: label_angle_deg(c.p, end_px),
            visible: None,
        });
    }
    // labelme on Windows writes `..\images\a.jpg`
    Ok((lm.image_path.replace('\\', "/"), objects))
}

/// Scale a label's pixel coordinates from an image of `from` (w, h) to one
/// of `to` (w, h), with pixel centres at integers. The angle is recomputed.
pub fn scale_object(o: &LabelObject, from: [u32; 2], to: [u32; 2]) -> LabelObject {
    let s = |p: [f64; 2]| {
        [
            (p[0] + 0.5) * f64::from(to[0]) / f64::from(from[0]) - 0.5,
            (p[1] + 0.5) * f64::from(to[1]) / f64::from(from[1]) - 0.5,
        ]
    };
    let (c, e) = (s(o.center_px), s(o.end_px));
    LabelObject {
        class: o.class.clone(),
        center_px: c,
        end_px: e,
        angle_deg: label_angle_deg(c, e),
        visible: o.visible,
    }
}

/// The config's classes as a dataset records them.
pub fn dataset_classes(cfg: &CellConfig) -> Vec<DatasetClass> {
    cfg.classes
        .iter()
        .map(|c| DatasetClass {
            name: c.name.clone(),
            colour: c.colour,
            symmetry_deg: c.symmetry_rad.to_degrees(),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn classes() -> Vec<DatasetClass> {
        vec![
            DatasetClass {
                name: "plastic".into(),
                colour: [0, 255, 0],
                symmetry_deg: 180.0,
            },
            DatasetClass {
                name: "metal-a".into(),
                colour: [0, 0, 255],
                symmetry_deg: 180.0,
            },
        ]
    }

    #[test]
    fn angle_convention_is_counter_clockwise_on_screen() {
        assert!((label_angle_deg([10.0, 10.0], [10.0, 0.0]) - 90.0).abs() < 1e-12);
        assert!((label_angle_deg([10.0, 10.0], [0.0, 10.0]) - 180.0).abs() < 1e-12);
    }

    #[test]
    fn symmetric_classes_take_the_right_hand_end() {
        let a = [20.0, 10.0];
        let b = [0.0, 12.0];
        assert_eq!(canonical_end(180.0, a, b), a);
        assert_eq!(canonical_end(180.0, b, a), a);
        // straight up (90 deg) is in, straight down (-90) is out
        assert_eq!(canonical_end(180.0, [5.0, 20.0], [5.0, 0.0]), [5.0, 0.0]);
        // no symmetry: the true end stays
        assert_eq!(canonical_end(360.0, b, a), b);
    }

    #[test]
    fn labelme_points_pair_by_group_and_by_distance() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("a.json");
        std::fs::write(
            &p,
            r#"{"version":"5.0","imagePath":"a.jpg","imageWidth":640,"imageHeight":480,"shapes":[
              {"label":"plastic","points":[[100,100]],"group_id":1,"shape_type":"point"},
              {"label":"plastic","points":[[200,100]],"group_id":2,"shape_type":"point"},
              {"label":"plastic:end","points":[[205,130]],"group_id":1,"shape_type":"point"},
              {"label":"plastic:end","points":[[120,100]],"group_id":2,"shape_type":"point"},
              {"label":"metal-a","points":[[300,300]],"group_id":null,"shape_type":"point"},
              {"label":"metal-a:end","points":[[300,280]],"group_id":null,"shape_type":"point"},
              {"label":"plastic","points":[[1,1],[2,2]],"shape_type":"rectangle"}]}"#,
        )
        .expect("write");
        let (img, objs) = labelme_objects(&p, &classes()).expect("import");
        assert_eq!(img, "a.jpg");
        assert_eq!(objs.len(), 3);
        // group ids win over distance
        assert_eq!(objs[0].end_px, [205.0, 130.0]);
        // group 2's end (120, 100) is its left-hand end: a symmetric part
        // takes the right-hand one, mirrored through the centre
        assert_eq!(objs[1].end_px, [280.0, 100.0]);
        assert!(objs[1].angle_deg.abs() < 1e-9);
        assert!((objs[2].angle_deg - 90.0).abs() < 1e-9);
    }

    #[test]
    fn labelme_errors_name_the_file_and_class() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("b.json");
        std::fs::write(
            &p,
            r#"{"imagePath":"b.jpg","shapes":[{"label":"plastic","points":[[1,2]]}]}"#,
        )
        .expect("write");
        let e = labelme_objects(&p, &classes()).expect_err("no end point");
        assert!(e.to_string().contains("b.json") && e.to_string().contains("plastic:end"));
        std::fs::write(
            &p,
            r#"{"imagePath":"b.jpg","shapes":[{"label":"glass","points":[[1,2]]}]}"#,
        )
        .expect("write");
        let e = labelme_objects(&p, &classes()).expect_err("unknown class");
        assert!(matches!(e, DatasetError::UnknownClass { ref class, .. } if class == "glass"));
    }

    #[test]
    fn labelme_windows_image_paths_use_slashes() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("c.json");
        std::fs::write(
            &p,
            r#"{"imagePath":"..\\photos\\c.png","shapes":[
              {"label":"plastic","points":[[10,20]]},{"label":"plastic:end","points":[[30,20]]}]}"#,
        )
        .expect("write");
        let (img, objs) = labelme_objects(&p, &classes()).expect("import");
        assert_eq!(img, "../photos/c.png");
        assert_eq!(objs.len(), 1);
    }

    #[test]
    fn scaling_keeps_pixel_centres() {
        let o = LabelObject {
            class: "plastic".into(),
            center_px: [319.5, 239.5],
            end_px: [639.5, 239.5],
            angle_deg: 0.0,
            visible: Some(0.7),
        };
        let s = scale_object(&o, [640, 480], [288, 288]);
        assert!((s.center_px[0] - 143.5).abs() < 1e-9 && (s.center_px[1] - 143.5).abs() < 1e-9);
        assert!((s.end_px[0] - 287.5).abs() < 1e-9);
        assert_eq!(
            s.visible,
            Some(0.7),
            "the visible share goes with the label"
        );
    }

    #[test]
    fn dataset_round_trip_and_targets() {
        let dir = tempfile::tempdir().expect("tempdir");
        let label = FrameLabel {
            image: "images/000000.png".into(),
            width: 64,
            height: 48,
            objects: vec![LabelObject {
                class: "metal-a".into(),
                center_px: [30.0, 20.0],
                end_px: [45.0, 20.0],
                angle_deg: 0.0,
                visible: None,
            }],
        };
        write_json(&dir.path().join("labels/000000.json"), &label).expect("label");
        let index = DatasetIndex {
            format: DATASET_FORMAT.into(),
            source: "photos".into(),
            size: 64,
            seed: None,
            backgrounds: vec![],
            classes: classes(),
            target: TargetSpec::default(),
            command: None,
            frames: vec![FrameEntry {
                image: "images/000000.png".into(),
                label: "labels/000000.json".into(),
                frame: None,
            }],
        };
        write_json(&dir.path().join("dataset.json"), &index).expect("index");
        let ds = Dataset::open(dir.path()).expect("open");
        assert_eq!(ds.label(&ds.index.frames[0]).expect("label"), label);
        assert_eq!(ds.render_targets(TargetCase::One).expect("render"), 1);
        let t = image::open(dir.path().join("targets-case1/000000.png"))
            .expect("target png")
            .to_rgb8();
        // case 1: big circle at 30 - 0.7 * 15 = 19.5 .. its brightest pixels are blue
        let p = t.get_pixel(19, 20).0;
        assert!(p[2] > 200 && p[0] == 0 && p[1] == 0, "{p:?}");
        // unknown class in a label is an error naming the file
        let mut bad = label.clone();
        bad.objects[0].class = "glass".into();
        write_json(&dir.path().join("labels/000000.json"), &bad).expect("label");
        let e = ds.label(&ds.index.frames[0]).expect_err("unknown class");
        assert!(e.to_string().contains("000000.json"));
    }
}
