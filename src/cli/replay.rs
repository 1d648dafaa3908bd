//! `pickcell replay FILE.mcap`: the cycle table of a recording, and the
//! annotated frames of one cycle.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;
use pickcell::record::Topic;
use pickcell::vision::Detection;
use serde_json::Value;

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// A recording made with `--record` (dry-run, pick)
    pub file: PathBuf,
    /// Write the frames of this cycle (from 1), with what the localizer
    /// found drawn over them, to --frames
    #[arg(long, value_name = "N", requires = "frames", value_parser = super::num::positive_count)]
    pub cycle: Option<usize>,
    /// Folder for the frames of --cycle (created)
    #[arg(long, value_name = "DIR", requires = "cycle")]
    pub frames: Option<PathBuf>,
    /// Print the table as JSON lines (one cycle report each)
    #[arg(long)]
    pub json: bool,
}

/// One message of the recording: topic, log time (ns), JSON body.
struct Recorded {
    topic: Topic,
    log_ns: u64,
    body: Value,
}

fn read(path: &Path) -> Result<Vec<Recorded>> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let stream = mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{}: not an MCAP file", path.display()))?;
    let mut out = Vec::new();
    for m in stream {
        let m = m.with_context(|| format!("{}: a damaged record", path.display()))?;
        let Some(topic) = Topic::from_name(&m.channel.topic) else {
            continue;
        };
        let body: Value = serde_json::from_slice(&m.data).with_context(|| {
            format!(
                "{}: a {} message is not JSON",
                path.display(),
                m.channel.topic
            )
        })?;
        out.push(Recorded {
            topic,
            log_ns: m.log_time,
            body,
        });
    }
    out.sort_by_key(|r| r.log_ns);
    Ok(out)
}

/// The string field `key` of `v`, or empty.
fn text(v: &Value, key: &str) -> String {
    v.get(key)
        .and_then(Value::as_str)
        .unwrap_or_default()
        .to_string()
}

fn num(v: &Value, path: &[&str]) -> Option<f64> {
    let mut v = v;
    for k in path {
        v = v.get(k)?;
    }
    v.as_f64()
}

pub fn run(a: ReplayArgs) -> Result<ExitCode> {
    let msgs = read(&a.file)?;
    let cycles: Vec<&Value> = msgs
        .iter()
        .filter(|m| m.topic == Topic::Cycle)
        .map(|m| &m.body)
        .collect();
    if a.json {
        for c in &cycles {
            println!("{c}");
        }
    } else {
        println!(
            "{:>5} {:<20} {:<12} {:>14} {:>8} {:>6} {:>8} {:>8} {:>8} {:>8}",
            "cycle",
            "outcome",
            "object",
            "target cm",
            "attempts",
            "moves",
            "pick s",
            "place s",
            "cycle s",
            "least s"
        );
        for (k, c) in cycles.iter().enumerate() {
            let s = |p: &[&str]| {
                num(c, p).map_or_else(|| "-".to_string(), |v| format!("{:.1}", v / 1000.0))
            };
            let target = c.get("target");
            let at = target
                .and_then(|t| {
                    Some(format!(
                        "({:.1}, {:.1})",
                        num(t, &["x_cm"])?,
                        num(t, &["y_cm"])?
                    ))
                })
                .unwrap_or_else(|| "-".into());
            println!(
                "{:>5} {:<20} {:<12} {:>14} {:>8} {:>6} {:>8} {:>8} {:>8} {:>8}",
                k + 1,
                c.get("outcome").and_then(Value::as_str).unwrap_or("?"),
                c.get("class").and_then(Value::as_str).unwrap_or("-"),
                at,
                c.get("attempts").and_then(Value::as_u64).unwrap_or(0),
                c.get("moves").and_then(Value::as_u64).unwrap_or(0),
                s(&["timings", "picking_ms"]),
                s(&["timings", "placing_ms"]),
                s(&["timings", "complete_ms"]),
                s(&["timings", "lower_bound_ms"]),
            );
        }
        let count = |t: Topic| msgs.iter().filter(|m| m.topic == t).count();
        println!(
            "{}: {} cycles, {} frames, {} motor commands, {} protocol lines out, {} in, {} state steps, {} pose estimates",
            a.file.display(),
            cycles.len(),
            count(Topic::Camera),
            count(Topic::MotorCommand),
            count(Topic::LinkOut),
            count(Topic::LinkIn),
            count(Topic::State),
            count(Topic::Pose)
        );
    }
    if let (Some(n), Some(dir)) = (a.cycle, &a.frames) {
        let written = write_cycle_frames(&msgs, n, dir)?;
        if written == 0 {
            bail!(
                "{}: cycle {n} is not in the recording ({} cycles) or took no picture",
                a.file.display(),
                cycles.len()
            );
        }
        eprintln!("wrote {written} frames of cycle {n} to {}", dir.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// The frames of cycle `n` (from its start to its report), each with the
/// detections found in it drawn; how many were written.
fn write_cycle_frames(msgs: &[Recorded], n: usize, dir: &Path) -> Result<usize> {
    use opencv::core::{Mat, Vector};
    use opencv::imgcodecs;
    // cycle k runs from the k-th StartCycle step to the k-th report
    let mut started = 0;
    let mut ended = 0;
    let mut inside = false;
    let mut frames: Vec<(usize, Vec<u8>, String)> = Vec::new();
    let mut dets: Vec<(String, Vec<Detection>)> = Vec::new();
    for m in msgs {
        match m.topic {
            Topic::State if m.body.get("event").and_then(Value::as_str) == Some("StartCycle") => {
                started += 1;
                inside = started == n;
            }
            Topic::Cycle => {
                ended += 1;
                if ended == n {
                    inside = false;
                }
            }
            Topic::Camera if inside => {
                use base64::Engine;
                let id = text(&m.body, "frame_id");
                let jpeg = base64::engine::general_purpose::STANDARD
                    .decode(text(&m.body, "data"))
                    .context("a camera frame's data is not base64")?;
                frames.push((frames.len(), jpeg, id));
            }
            Topic::Detections if inside => {
                let id = text(&m.body, "frame_id");
                let d: Vec<Detection> =
                    serde_json::from_value(m.body.get("detections").cloned().unwrap_or_default())
                        .context("a detections message")?;
                dets.push((id, d));
            }
            _ => {}
        }
    }
    if frames.is_empty() {
        return Ok(0);
    }
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    for (k, jpeg, id) in &frames {
        let buf = Vector::<u8>::from_slice(jpeg);
        let img: Mat = imgcodecs::imdecode(&buf, imgcodecs::IMREAD_COLOR)
            .with_context(|| format!("frame {k} ({id}): not a JPEG"))?;
        let found: Vec<Detection> = dets
            .iter()
            .filter(|(f, _)| f == id)
            .flat_map(|(_, d)| d.clone())
            .collect();
        let out = pickcell::vision::draw::annotate(&img, &found)?;
        let path = dir.join(format!("cycle{n:03}-frame{k:03}.png"));
        let ok = imgcodecs::imwrite(&path.to_string_lossy(), &out, &Vector::new())
            .with_context(|| format!("{}: cannot write", path.display()))?;
        if !ok {
            bail!("{}: cannot write", path.display());
        }
    }
    Ok(frames.len())
}
