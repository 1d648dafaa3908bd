//! The U-Net paper's evaluation of a localizer on a labelled dataset.
//!
//! A detection is correct when its class is right and its centre lies within
//! 2 px of a labelled object's centre (each object matched at most once,
//! nearest pairs first). Per class: precision, recall, mean angle error (of
//! the correct detections, modulo the class's symmetry) and mean centre
//! error; the macro average over classes is the paper's Table II figure.
//!
//! Parts less than [`MIN_VISIBLE`] visible (covered by other parts or by
//! clutter) are neither to be found nor false when found: they count in no
//! figure but the recall per visible share ([`VisibleBin`]).
//! Pure: frames' truths and detections go in, a report comes out.

use std::collections::BTreeMap;

use serde::Serialize;

/// The paper's correctness radius (px).
pub const CORRECT_RADIUS_PX: f64 = 2.0;

/// A part must show at least this share of its top to be one a localizer
/// has to find (issue 18: "parts at least half visible").
pub const MIN_VISIBLE: f64 = 0.5;

/// Visible-share bins of [`EvalReport::by_visible`] (lower edges; the last
/// bin ends at 1 inclusive).
pub const VISIBLE_BINS: [f64; 6] = [0.0, 0.25, 0.5, 0.75, 0.9, 1.0];

/// A labelled object of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub class: String,
    /// centre (px, image frame)
    pub center_px: [f64; 2],
    /// degrees, `atan2(-dv, du)`
    pub angle_deg: f64,
    /// the class looks the same after this rotation (degrees)
    pub symmetry_deg: f64,
    /// share of its top in view (1: all)
    pub visible: f64,
}

/// A localizer's detection of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Predicted {
    pub class: String,
    pub center_px: [f64; 2],
    pub angle_deg: f64,
    /// the pose is the refinement's (`Method::UnetRefined`), not the network's
    pub refined: bool,
}

/// Smallest absolute angle difference (deg) modulo `symmetry_deg`: the
/// one definition, [`super::angle_diff_deg`].
pub use super::angle_diff_deg as angle_err_deg;

/// Figures of one class.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassReport {
    /// labelled objects
    pub objects: usize,
    /// detections made
    pub detections: usize,
    /// correct detections
    pub correct: usize,
    /// correct / detections (null without detections)
    pub precision: Option<f64>,
    /// correct / objects (null without objects)
    pub recall: Option<f64>,
    /// over the correct detections (null without any)
    pub mean_angle_err_deg: Option<f64>,
    pub max_angle_err_deg: Option<f64>,
    pub mean_center_err_px: Option<f64>,
    pub max_center_err_px: Option<f64>,
}

/// Recall of the parts whose visible share lies in `[from, to)` (the last
/// bin: `[from, 1]`), over all classes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VisibleBin {
    pub from: f64,
    pub to: f64,
    pub objects: usize,
    pub found: usize,
}

/// The report (`pickcell eval --json` prints it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalReport {
    pub frames: usize,
    pub objects: usize,
    pub detections: usize,
    pub correct: usize,
    /// macro average over the classes that have objects or detections
    pub precision: f64,
    /// macro average over the classes that have objects
    pub recall: f64,
    pub per_class: BTreeMap<String, ClassReport>,
    /// over all correct detections (null without any)
    pub mean_angle_err_deg: Option<f64>,
    pub mean_center_err_px: Option<f64>,
    pub max_angle_err_deg: Option<f64>,
    pub max_center_err_px: Option<f64>,
    /// correct detections whose pose the refinement gave (issue 18: at
    /// least 98 % of the correct ones on photographed tables)
    pub correct_refined: usize,
    /// parts less than [`MIN_VISIBLE`] visible, left out of the figures above
    pub hidden_objects: usize,
    /// recall per visible share; empty when every part was wholly in view
    pub by_visible: Vec<VisibleBin>,
}

/// What one frame came to ([`Evaluator::add_frame`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameOutcome {
    /// correct detections
    pub correct: usize,
    /// indices of the truths at least [`MIN_VISIBLE`] visible that no
    /// detection found
    pub missed: Vec<usize>,
    /// indices of the detections that matched no part (false detections)
    pub false_detections: Vec<usize>,
}

#[derive(Default)]
struct Acc {
    objects: usize,
    detections: usize,
    angle: Vec<f64>,
    center: Vec<f64>,
}

/// Accumulates frames and makes the report.
#[derive(Default)]
pub struct Evaluator {
    frames: usize,
    classes: BTreeMap<String, Acc>,
    hidden: usize,
    correct_refined: usize,
    /// per bin of [`VISIBLE_BINS`]: parts, found
    bins: Vec<(usize, usize)>,
    partly_hidden_seen: bool,
}

fn bin_of(visible: f64) -> usize {
    let last = VISIBLE_BINS.len() - 2;
    (0..=last)
        .rev()
        .find(|&i| visible >= VISIBLE_BINS[i])
        .unwrap_or(0)
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn max(v: &[f64]) -> Option<f64> {
    v.iter().copied().reduce(f64::max)
}

impl Evaluator {
    pub fn new() -> Evaluator {
        Evaluator::default()
    }

    /// Add one frame; returns its correct detections, missed parts and
    /// false detections.
    pub fn add_frame(&mut self, truths: &[Truth], preds: &[Predicted]) -> FrameOutcome {
        self.frames += 1;
        if self.bins.is_empty() {
            self.bins = vec![(0, 0); VISIBLE_BINS.len() - 1];
        }
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ti, t) in truths.iter().enumerate() {
            for (pi, p) in preds.iter().enumerate() {
                if p.class != t.class {
                    continue;
                }
                let d = (p.center_px[0] - t.center_px[0]).hypot(p.center_px[1] - t.center_px[1]);
                if d <= CORRECT_RADIUS_PX {
                    pairs.push((d, ti, pi));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut t_used = vec![false; truths.len()];
        // per detection, the part it was matched to
        let mut p_match: Vec<Option<usize>> = vec![None; preds.len()];
        let mut correct = 0;
        for (d, ti, pi) in pairs {
            if t_used[ti] || p_match[pi].is_some() {
                continue;
            }
            t_used[ti] = true;
            p_match[pi] = Some(ti);
            let t = &truths[ti];
            if t.visible < MIN_VISIBLE {
                continue;
            }
            correct += 1;
            self.correct_refined += usize::from(preds[pi].refined);
            let acc = self.classes.entry(t.class.clone()).or_default();
            acc.center.push(d);
            acc.angle.push(angle_err_deg(
                preds[pi].angle_deg,
                t.angle_deg,
                t.symmetry_deg,
            ));
        }
        let mut missed = Vec::new();
        for (ti, t) in truths.iter().enumerate() {
            if t.visible < 1.0 {
                self.partly_hidden_seen = true;
            }
            let b = bin_of(t.visible);
            self.bins[b].0 += 1;
            if t_used[ti] {
                self.bins[b].1 += 1;
            }
            if t.visible < MIN_VISIBLE {
                self.hidden += 1;
            } else {
                self.classes.entry(t.class.clone()).or_default().objects += 1;
                if !t_used[ti] {
                    missed.push(ti);
                }
            }
        }
        let mut false_detections = Vec::new();
        for (pi, (p, m)) in preds.iter().zip(&p_match).enumerate() {
            // a part found that need not have been is neither right nor wrong
            if m.is_none_or(|ti| truths[ti].visible >= MIN_VISIBLE) {
                self.classes.entry(p.class.clone()).or_default().detections += 1;
            }
            if m.is_none() {
                false_detections.push(pi);
            }
        }
        FrameOutcome {
            correct,
            missed,
            false_detections,
        }
    }

    /// The report over the frames added so far.
    pub fn report(&self) -> EvalReport {
        let mut per_class = BTreeMap::new();
        let (mut all_angle, mut all_center) = (Vec::new(), Vec::new());
        let (mut precisions, mut recalls) = (Vec::new(), Vec::new());
        let (mut objects, mut detections, mut correct) = (0, 0, 0);
        for (name, a) in &self.classes {
            let ok = a.center.len();
            let precision = if a.detections > 0 {
                Some(ok as f64 / a.detections as f64)
            } else if a.objects > 0 {
                // no detections at all: nothing wrong was said
                Some(1.0)
            } else {
                None
            };
            let recall = (a.objects > 0).then(|| ok as f64 / a.objects as f64);
            if let Some(p) = precision {
                precisions.push(p);
            }
            if let Some(r) = recall {
                recalls.push(r);
            }
            objects += a.objects;
            detections += a.detections;
            correct += ok;
            all_angle.extend_from_slice(&a.angle);
            all_center.extend_from_slice(&a.center);
            per_class.insert(
                name.clone(),
                ClassReport {
                    objects: a.objects,
                    detections: a.detections,
                    correct: ok,
                    precision,
                    recall,
                    mean_angle_err_deg: mean(&a.angle),
                    max_angle_err_deg: max(&a.angle),
                    mean_center_err_px: mean(&a.center),
                    max_center_err_px: max(&a.center),
                },
            );
        }
        EvalReport {
            frames: self.frames,
            objects,
            detections,
            correct,
            precision: mean(&precisions).unwrap_or(1.0),
            recall: mean(&recalls).unwrap_or(1.0),
            per_class,
            mean_angle_err_deg: mean(&all_angle),
            mean_center_err_px: mean(&all_center),
            max_angle_err_deg: max(&all_angle),
            max_center_err_px: max(&all_center),
            correct_refined: self.correct_refined,
            hidden_objects: self.hidden,
            by_visible: if self.partly_hidden_seen {
                self.bins
                    .iter()
                    .enumerate()
                    .map(|(i, &(objects, found))| VisibleBin {
                        from: VISIBLE_BINS[i],
                        to: VISIBLE_BINS[i + 1],
                        objects,
                        found,
                    })
                    .collect()
            } else {
                Vec::new()
            },
        }
    }
}

/// The SIFT benchmarks' matching radius (px): a detection farther than
/// this from every object of its class is a false positive.
pub const SIFT_MATCH_RADIUS_PX: f64 = 15.0;

/// The SIFT benchmarks' matching (`bench-sift` and the SIFT tests): each
/// detection, in the order given, takes the nearest object of its class
/// not yet taken, if that lies within `radius_px`. Per detection, the index
/// of its object (`None`: a false positive). Items are (class, centre px).
pub fn match_in_order(
    dets: &[(&str, [f64; 2])],
    truth: &[(&str, [f64; 2])],
    radius_px: f64,
) -> Vec<Option<usize>> {
    let mut used = vec![false; truth.len()];
    dets.iter()
        .map(|(class, c)| {
            let best = truth
                .iter()
                .enumerate()
                .filter(|(i, t)| !used[*i] && t.0 == *class)
                .map(|(i, t)| (i, (t.1[0] - c[0]).hypot(t.1[1] - c[1])))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            match best {
                Some((i, e)) if e < radius_px => {
                    used[i] = true;
                    Some(i)
                }
                _ => None,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_order_matching_takes_the_nearest_free_object_of_the_class() {
        let truth = [
            ("a", [10.0, 10.0]),
            ("a", [30.0, 10.0]),
            ("b", [10.0, 12.0]),
        ];
        let dets = [
            ("a", [12.0, 10.0]), // nearest a: 0
            ("a", [11.0, 10.0]), // 0 is taken: 1, 19 px away, is too far
            ("b", [10.0, 10.0]), // its own class only
            ("c", [10.0, 10.0]), // no such class
            ("a", [29.0, 10.0]), // 1
        ];
        assert_eq!(
            match_in_order(&dets, &truth, SIFT_MATCH_RADIUS_PX),
            vec![Some(0), None, Some(2), None, Some(1)]
        );
        assert_eq!(
            match_in_order(&dets[1..2], &truth[1..2], 20.0),
            vec![Some(0)]
        );
    }

    fn t(class: &str, u: f64, v: f64, a: f64) -> Truth {
        Truth {
            class: class.into(),
            center_px: [u, v],
            angle_deg: a,
            symmetry_deg: 180.0,
            visible: 1.0,
        }
    }

    fn p(class: &str, u: f64, v: f64, a: f64) -> Predicted {
        Predicted {
            class: class.into(),
            center_px: [u, v],
            angle_deg: a,
            refined: false,
        }
    }

    #[test]
    fn only_correct_refined_detections_count_as_refined_correct() {
        let refined = |u: f64, v: f64| Predicted {
            refined: true,
            ..p("a", u, v, 0.0)
        };
        let mut ev = Evaluator::new();
        // a refined correct detection, an unrefined correct one, a refined
        // false one, and a refined one of a part mostly hidden (no figure)
        ev.add_frame(
            &[
                t("a", 10.0, 10.0, 0.0),
                t("a", 50.0, 50.0, 0.0),
                Truth {
                    visible: 0.2,
                    ..t("a", 90.0, 90.0, 0.0)
                },
            ],
            &[
                refined(10.0, 10.5),
                p("a", 50.0, 50.0, 0.0),
                refined(200.0, 200.0),
                refined(90.0, 90.0),
            ],
        );
        let r = ev.report();
        assert_eq!((r.correct, r.correct_refined), (2, 1));
    }

    #[test]
    fn parts_mostly_hidden_are_neither_missed_nor_false_and_recall_is_binned() {
        let mut ev = Evaluator::new();
        let hidden = |u: f64, v: f64, share: f64| Truth {
            visible: share,
            ..t("a", u, v, 0.0)
        };
        // a fully seen part found; a 60 % visible one missed; a 30 % visible
        // one found (not counted) and a 10 % visible one not found (not
        // missed); one false detection
        let out = ev.add_frame(
            &[
                t("a", 10.0, 10.0, 0.0),
                hidden(50.0, 50.0, 0.6),
                hidden(90.0, 90.0, 0.3),
                hidden(130.0, 130.0, 0.1),
            ],
            &[
                p("a", 10.0, 10.5, 0.0),
                p("a", 90.0, 90.0, 0.0),
                p("a", 200.0, 200.0, 0.0),
            ],
        );
        assert_eq!((out.missed, out.false_detections), (vec![1], vec![2]));
        let r = ev.report();
        assert_eq!((r.objects, r.detections, r.correct), (2, 2, 1));
        assert_eq!(r.hidden_objects, 2);
        assert!((r.recall - 0.5).abs() < 1e-12 && (r.precision - 0.5).abs() < 1e-12);
        let bins: Vec<(f64, usize, usize)> = r
            .by_visible
            .iter()
            .map(|b| (b.from, b.objects, b.found))
            .collect();
        assert_eq!(
            bins,
            vec![
                (0.0, 1, 0),
                (0.25, 1, 1),
                (0.5, 1, 0),
                (0.75, 0, 0),
                (0.9, 1, 1)
            ]
        );
        // wholly visible parts only: no bins
        let mut ev = Evaluator::new();
        ev.add_frame(&[t("a", 1.0, 1.0, 0.0)], &[]);
        assert!(ev.report().by_visible.is_empty());
    }

    #[test]
    fn angle_error_respects_symmetry() {
        assert!((angle_err_deg(179.0, -179.0, 360.0) - 2.0).abs() < 1e-9);
        assert!(angle_err_deg(10.0, -170.0, 180.0).abs() < 1e-9);
        assert!((angle_err_deg(10.0, -170.0, 360.0) - 180.0).abs() < 1e-9);
        assert!((angle_err_deg(89.5, -89.5, 180.0) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn the_paper_metrics_on_a_hand_made_case() {
        let mut ev = Evaluator::new();
        // frame 1: a correct, b off by 2.5 px (wrong), c with the wrong class
        let ok = ev.add_frame(
            &[t("a", 10.0, 10.0, 0.0), t("b", 50.0, 50.0, 30.0)],
            &[
                p("a", 11.0, 10.0, 0.5),
                p("b", 52.5, 50.0, 30.0),
                p("c", 10.0, 10.0, 0.0),
            ],
        );
        assert_eq!(ok.correct, 1);
        // b is missed (2.5 px off); b's and c's detections are false
        assert_eq!((ok.missed, ok.false_detections), (vec![1], vec![1, 2]));
        // frame 2: b found twice: one correct (angle off by 180 = 0), one extra
        let ok = ev.add_frame(
            &[t("b", 100.0, 100.0, 45.0)],
            &[p("b", 100.0, 101.0, -135.0), p("b", 100.5, 100.0, 45.0)],
        );
        assert_eq!(ok.correct, 1);
        assert!(ok.missed.is_empty());
        assert_eq!(ok.false_detections, vec![0]);
        let r = ev.report();
        assert_eq!((r.frames, r.objects, r.detections, r.correct), (2, 3, 5, 2));
        let a = &r.per_class["a"];
        assert_eq!((a.precision, a.recall), (Some(1.0), Some(1.0)));
        assert!((a.mean_angle_err_deg.expect("angle") - 0.5).abs() < 1e-12);
        let b = &r.per_class["b"];
        assert_eq!(b.precision, Some(1.0 / 3.0));
        assert_eq!(b.recall, Some(0.5));
        // nearest first: the 0.5 px detection is the match, angle error 0
        assert!((b.mean_center_err_px.expect("centre") - 0.5).abs() < 1e-12);
        assert!(b.mean_angle_err_deg.expect("angle").abs() < 1e-12);
        let c = &r.per_class["c"];
        assert_eq!((c.precision, c.recall), (Some(0.0), None));
        // macro: precision over a, b, c; recall over a, b
        assert!((r.precision - (1.0 + 1.0 / 3.0 + 0.0) / 3.0).abs() < 1e-12);
        assert!((r.recall - 0.75).abs() < 1e-12);
        assert!((r.mean_center_err_px.expect("centre") - 0.75).abs() < 1e-12);
        let json = serde_json::to_value(&r).expect("json");
        for k in [
            "frames",
            "objects",
            "precision",
            "recall",
            "per_class",
            "mean_angle_err_deg",
            "mean_center_err_px",
        ] {
            assert!(json.get(k).is_some(), "{k}");
        }
    }
}
