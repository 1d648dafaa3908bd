//! PNG pictures for people: the reachable workspace, and (for the cell's
//! reports) bar and scatter plots. Drawing uses `plotters` with a TrueType
//! font from the system (Debian's fonts-dejavu-core, installed by set-up).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use nalgebra::Point3;
use plotters::prelude::*;

use crate::arm::ArmModel;
use crate::config::CellConfig;

/// Fonts looked for, in order.
pub const FONT_PATHS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/local/share/fonts/DejaVuSans.ttf",
];

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("no font for plot text: none of {paths} exists (install fonts-dejavu-core)")]
    NoFont { paths: String },
    #[error("{path}: cannot draw: {reason}")]
    Draw { path: PathBuf, reason: String },
    #[error("{path}: cannot write: {reason}")]
    Write { path: PathBuf, reason: String },
}

static FONT: OnceLock<Result<(), String>> = OnceLock::new();

/// Register the system font with plotters once per process.
pub fn init_fonts() -> Result<(), PlotError> {
    let r = FONT.get_or_init(|| {
        for p in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return Ok(());
                }
            }
        }
        Err(FONT_PATHS.join(", "))
    });
    r.clone().map_err(|paths| PlotError::NoFont { paths })
}

/// Map any drawing error to a [`PlotError`] naming the output file.
pub fn draw_err<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> PlotError + '_ {
    move |e| PlotError::Draw {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

type Root<'b> = DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>;

/// Draw the legend in the upper right.
fn finish<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>, out: &Path) -> Result<(), PlotError> {
    legend_at(chart, out, SeriesLabelPosition::UpperRight)
}

fn legend_at<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    out: &Path,
    pos: SeriesLabelPosition,
) -> Result<(), PlotError> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(pos)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(draw_err(out))?;
    Ok(())
}

/// Draw a `w` x `h` picture in memory with `draw`, then write it to `out`
/// (format from the extension). A file that cannot be written is one
/// [`PlotError::Write`] with the OS reason.
fn render(
    out: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&Root<'_>) -> Result<(), PlotError>,
) -> Result<(), PlotError> {
    let mut buf = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(&root)?;
        root.present().map_err(draw_err(out))?;
    }
    image::save_buffer(out, &buf, w, h, image::ExtendedColorType::Rgb8).map_err(|e| {
        PlotError::Write {
            path: out.to_path_buf(),
            reason: crate::vision::source::image_reason(&e),
        }
    })
}

/// Reachability of one table point at a given tip height.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reach {
    StraightDown,
    Relaxed,
    No,
}

/// Classify a table point (cm) at tip height `z_cm`.
pub fn reach_at(model: &ArmModel, pitch_pref: f64, x: f64, y: f64, z_cm: f64) -> Reach {
    let p = Point3::new(x, y, z_cm);
    let strict = ArmModel {
        pitch_relax_rad: 0.0,
        ..model.clone()
    };
    if strict.ik_table(p, pitch_pref).is_ok() {
        Reach::StraightDown
    } else if model.ik_table(p, pitch_pref).is_ok() {
        Reach::Relaxed
    } else {
        Reach::No
    }
}

/// Draw the table seen from above: the workspace, the region reachable
/// straight down and with relaxed pitch at tip height `z_cm`, keep-out zones,
/// the arm base, home tip and place spot.
pub fn draw_workspace(cfg: &CellConfig, z_cm: f64, out: &Path) -> Result<(), PlotError> {
    init_fonts()?;
    let model = ArmModel::from_config(cfg);
    let ws = &cfg.workspace;
    let bx = cfg.table.base_x_cm;
    let by = cfg.table.base_y_cm;
    let x0 = ws.x_cm.min.min(bx) - 3.0;
    let x1 = ws.x_cm.max.max(bx) + 3.0;
    let y0 = ws.y_cm.min.min(by) - 3.0;
    let y1 = ws.y_cm.max.max(by) + 3.0;
    let scale = 24.0; // px per cm
    let w = ((x1 - x0) * scale) as u32 + 120;
    let h = ((y1 - y0) * scale) as u32 + 110;
    let e = draw_err(out);
    render(out, (w, h), |root| {
        root.fill(&WHITE).map_err(&e)?;
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!("Reachable workspace at tip height {z_cm:.1} cm (table frame, cm)"),
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(&e)?;
        chart
            .configure_mesh()
            .x_desc("x (cm)")
            .y_desc("y (cm)")
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(&e)?;
        let step = 0.25;
        let green = RGBColor(120, 200, 120);
        let yellow = RGBColor(240, 210, 90);
        let mut cells = Vec::new();
        let mut y = y0;
        while y < y1 {
            let mut x = x0;
            while x < x1 {
                let c = match reach_at(
                    &model,
                    cfg.grasp.pitch_preferred_rad,
                    x + step / 2.0,
                    y + step / 2.0,
                    z_cm,
                ) {
                    Reach::StraightDown => Some(green),
                    Reach::Relaxed => Some(yellow),
                    Reach::No => None,
                };
                if let Some(c) = c {
                    cells.push(Rectangle::new([(x, y), (x + step, y + step)], c.filled()));
                }
                x += step;
            }
            y += step;
        }
        chart.draw_series(cells).map_err(&e)?;
        // workspace outline
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(ws.x_cm.min, ws.y_cm.min), (ws.x_cm.max, ws.y_cm.max)],
                BLACK.stroke_width(2),
            )))
            .map_err(&e)?
            .label("workspace (camera view)")
            .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], BLACK.stroke_width(2)));
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, 0.0), (0.0, 0.0)],
                green.filled(),
            )))
            .map_err(&e)?
            .label("reachable straight down")
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], green.filled()));
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, 0.0), (0.0, 0.0)],
                yellow.filled(),
            )))
            .map_err(&e)?
            .label(format!(
                "reachable with pitch relaxed up to {:.0} deg",
                cfg.grasp.pitch_relax_rad.to_degrees()
            ))
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], yellow.filled()));
        for k in &ws.keepout {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(k.x_cm.min, k.y_cm.min), (k.x_cm.max, k.y_cm.max)],
                    RED.mix(0.5).filled(),
                )))
                .map_err(&e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    format!("keep-out: {}", k.name),
                    (k.x_cm.min, k.y_cm.min - 0.6),
                    ("sans-serif", 13).into_font().color(&RED),
                )))
                .map_err(&e)?;
        }
        let home = model.fk_table(&cfg.home).tip_cm;
        let marks = [
            ("arm base", (bx, by), BLACK),
            ("home (tip)", (home[0], home[1]), BLUE),
            ("place", (cfg.place_cm[0], cfg.place_cm[1]), MAGENTA),
            ("(13, 10) cm", (13.0, 10.0), RGBColor(90, 90, 90)),
        ];
        for (name, (mx, my), col) in marks {
            chart
                .draw_series(std::iter::once(Circle::new((mx, my), 6, col.filled())))
                .map_err(&e)?;
            chart
                .draw_series(std::iter::once(Text::new(
                    name.to_string(),
                    (mx + 0.4, my + 0.4),
                    ("sans-serif", 14).into_font().color(&col),
                )))
                .map_err(&e)?;
        }
        finish(&mut chart, out)
    })
}

/// One bar of the cycle timing plot: phase times in seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct TimingBar {
    pub label: String,
    pub recognition_s: f64,
    pub picking_s: f64,
    pub placing_s: f64,
    /// the rest of the cycle (confirmations, homing)
    pub other_s: f64,
    /// the least arm time the cycle's pick and place could take, drawn as a
    /// black line across the bar (None: not drawn)
    pub lower_bound_s: Option<f64>,
}

/// Least drawn height of the recognition segment (px): recognition takes
/// milliseconds against seconds of arm motion, so its true height would be
/// under a pixel; its ms are written under each bar.
pub const MIN_RECOGNITION_PX: i32 = 5;

/// Stacked bars of each cycle's phase times (like the SIFT paper's Fig. 6),
/// no cycle marked failed. See [`draw_cycle_timings`].
pub fn draw_timing_bars(bars: &[TimingBar], title: &str, out: &Path) -> Result<(), PlotError> {
    draw_cycle_timings(bars, &[], title, out)
}

/// Stacked bars of each cycle's phase times. Every cycle is labelled under
/// its bar with its recognition time in ms; the recognition segment is
/// drawn at least [`MIN_RECOGNITION_PX`] tall; a cycle whose `failed` entry
/// is true gets a red cross over its bar and a red FAIL under it (a
/// shorter `failed` counts the rest as successes). The legend stands beside
/// the chart, off the bars.
pub fn draw_cycle_timings(
    bars: &[TimingBar],
    failed: &[bool],
    title: &str,
    out: &Path,
) -> Result<(), PlotError> {
    init_fonts()?;
    let e = draw_err(out);
    let n = bars.len().max(1);
    let legend_w = 230u32;
    let bar_px = 34usize;
    let w = ((110 + bar_px * n) as u32 + legend_w).clamp(720, 16_000);
    let h = 480u32;
    let colours = [
        ("object recognition", RGBColor(40, 90, 200)),
        ("picking", RGBColor(230, 150, 60)),
        ("placing", RGBColor(100, 180, 100)),
        ("confirmations, homing", RGBColor(180, 180, 180)),
    ];
    let is_failed = |i: usize| failed.get(i).copied().unwrap_or(false);
    render(out, (w, h), |root| {
        root.fill(&WHITE).map_err(&e)?;
        let (plot, side) = root.split_horizontally(w - legend_w);
        let ymax = bars
            .iter()
            .map(|b| b.recognition_s + b.picking_s + b.placing_s + b.other_s)
            .fold(1.0, f64::max)
            * 1.12;
        let label_rows = 62;
        let mut chart = ChartBuilder::on(&plot)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(label_rows)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..n as f64, 0.0..ymax)
            .map_err(&e)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc("time (s)")
            .draw()
            .map_err(&e)?;
        // data units of one pixel, for the recognition segment's least height
        let (_, plot_h) = chart.plotting_area().dim_in_pixel();
        let s_per_px = ymax / f64::from(plot_h.max(1));
        let min_rec = f64::from(MIN_RECOGNITION_PX) * s_per_px;
        for (k, (_, col)) in colours.iter().enumerate() {
            let rects: Vec<_> = bars
                .iter()
                .enumerate()
                .map(|(i, b)| {
                    let parts = [
                        b.recognition_s.max(min_rec),
                        b.picking_s,
                        b.placing_s,
                        b.other_s,
                    ];
                    let y0: f64 = parts[..k].iter().sum();
                    let y1 = y0 + parts[k];
                    Rectangle::new([(i as f64 + 0.15, y0), (i as f64 + 0.85, y1)], col.filled())
                })
                .collect();
            chart.draw_series(rects).map_err(&e)?;
        }
        // the least arm time of each cycle: a black line across its bar
        for (i, b) in bars.iter().enumerate() {
            if let Some(lb) = b.lower_bound_s {
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(i as f64 + 0.05, lb), (i as f64 + 0.95, lb)],
                        BLACK.stroke_width(3),
                    )))
                    .map_err(&e)?;
            }
        }
        // failed cycles: a red cross just above the bar
        let crosses: Vec<_> = bars
            .iter()
            .enumerate()
            .filter(|(i, _)| is_failed(*i))
            .map(|(i, b)| {
                let top = b.recognition_s.max(min_rec) + b.picking_s + b.placing_s + b.other_s;
                Cross::new(
                    (i as f64 + 0.5, top + 9.0 * s_per_px),
                    6,
                    RED.stroke_width(3),
                )
            })
            .collect();
        chart.draw_series(crosses).map_err(&e)?;
        // rows under the axis: cycle label, recognition ms, FAIL
        let centre = |i: usize| chart.backend_coord(&(i as f64 + 0.5, 0.0));
        let (left, _) = chart.backend_coord(&(0.0, 0.0));
        let row_font = |size: u32, col: RGBColor| {
            ("sans-serif", size).into_font().color(&col).pos(
                plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Top,
                ),
            )
        };
        let caption_font = ("sans-serif", 12).into_font().color(&BLACK).pos(
            plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Right,
                plotters::style::text_anchor::VPos::Top,
            ),
        );
        let rows = [(6, "cycle"), (24, "recog. ms"), (42, "")];
        let y_axis = centre(0).1;
        for (dy, text) in rows {
            if !text.is_empty() {
                plot.draw(&Text::new(
                    text,
                    (left - 8, y_axis + dy),
                    caption_font.clone(),
                ))
                .map_err(&e)?;
            }
        }
        for (i, b) in bars.iter().enumerate() {
            let (x, y) = centre(i);
            plot.draw(&Text::new(b.label.clone(), (x, y + 6), row_font(13, BLACK)))
                .map_err(&e)?;
            plot.draw(&Text::new(
                format!("{:.0}", b.recognition_s * 1000.0),
                (x, y + 24),
                row_font(11, colours[0].1),
            ))
            .map_err(&e)?;
            if is_failed(i) {
                plot.draw(&Text::new("FAIL", (x, y + 42), row_font(12, RED)))
                    .map_err(&e)?;
            }
        }
        // the legend, beside the chart
        let key = |y: i32, text: String, col: RGBColor| -> Result<(), PlotError> {
            side.draw(&Rectangle::new([(8, y), (22, y + 14)], col.filled()))
                .map_err(&e)?;
            side.draw(&Text::new(text, (30, y), ("sans-serif", 13).into_font()))
                .map_err(&e)?;
            Ok(())
        };
        let mut y = 48;
        for (name, col) in colours {
            key(y, name.to_string(), col)?;
            y += 22;
        }
        side.draw(&Text::new(
            format!("(recognition: at least {MIN_RECOGNITION_PX} px tall;"),
            (30, y),
            ("sans-serif", 11).into_font(),
        ))
        .map_err(&e)?;
        side.draw(&Text::new(
            "its ms under each bar)",
            (30, y + 14),
            ("sans-serif", 11).into_font(),
        ))
        .map_err(&e)?;
        y += 40;
        if bars.iter().any(|b| b.lower_bound_s.is_some()) {
            side.draw(&PathElement::new(
                vec![(6, y + 7), (24, y + 7)],
                BLACK.stroke_width(3),
            ))
            .map_err(&e)?;
            side.draw(&Text::new(
                "least arm time (lower bound)",
                (30, y),
                ("sans-serif", 13).into_font(),
            ))
            .map_err(&e)?;
            y += 22;
        }
        side.draw(&Cross::new((15, y + 7), 6, RED.stroke_width(3)))
            .map_err(&e)?;
        side.draw(&Text::new(
            "failed cycle (FAIL under it)",
            (30, y),
            ("sans-serif", 13).into_font().color(&RED),
        ))
        .map_err(&e)?;
        Ok(())
    })
}

/// One pick drawn on the table plot.
#[derive(Debug, Clone, PartialEq)]
pub struct PickMark {
    /// where the controller aimed (table cm)
    pub target_cm: [f64; 2],
    /// where the object truly was (simulation only)
    pub true_cm: Option<[f64; 2]>,
    pub success: bool,
}

/// The table from above with each cycle's pick target (green: success, red:
/// failure), the true object positions (crosses) and the place spot.
pub fn draw_table_picks(cfg: &CellConfig, picks: &[PickMark], out: &Path) -> Result<(), PlotError> {
    init_fonts()?;
    let e = draw_err(out);
    let ws = &cfg.workspace;
    render(out, (820, 620), |root| {
        root.fill(&WHITE).map_err(&e)?;
        let mut chart = ChartBuilder::on(root)
            .caption(
                "Picks seen from above (table frame, cm)",
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(
                ws.x_cm.min - 1.0..ws.x_cm.max + 1.0,
                ws.y_cm.min.min(cfg.table.base_y_cm) - 1.0..ws.y_cm.max + 1.0,
            )
            .map_err(&e)?;
        chart
            .configure_mesh()
            .x_desc("x (cm)")
            .y_desc("y (cm)")
            .draw()
            .map_err(&e)?;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(ws.x_cm.min, ws.y_cm.min), (ws.x_cm.max, ws.y_cm.max)],
                BLACK.stroke_width(2),
            )))
            .map_err(&e)?;
        let ok = RGBColor(40, 160, 60);
        chart
            .draw_series(
                picks
                    .iter()
                    .filter(|p| p.success)
                    .map(|p| Circle::new((p.target_cm[0], p.target_cm[1]), 5, ok.filled())),
            )
            .map_err(&e)?
            .label("pick target, success")
            .legend(move |(x, y)| Circle::new((x + 6, y), 5, ok.filled()));
        chart
            .draw_series(
                picks
                    .iter()
                    .filter(|p| !p.success)
                    .map(|p| Circle::new((p.target_cm[0], p.target_cm[1]), 5, RED.filled())),
            )
            .map_err(&e)?
            .label("pick target, failed")
            .legend(|(x, y)| Circle::new((x + 6, y), 5, RED.filled()));
        chart
            .draw_series(
                picks
                    .iter()
                    .filter_map(|p| p.true_cm)
                    .map(|t| Cross::new((t[0], t[1]), 5, BLACK.stroke_width(1))),
            )
            .map_err(&e)?
            .label("true object centre")
            .legend(|(x, y)| Cross::new((x + 6, y), 5, BLACK));
        let place = (cfg.place_cm[0], cfg.place_cm[1]);
        chart
            .draw_series(std::iter::once(Circle::new(
                place,
                9,
                MAGENTA.stroke_width(2),
            )))
            .map_err(&e)?
            .label("place spot")
            .legend(|(x, y)| Circle::new((x + 6, y), 5, MAGENTA.stroke_width(2)));
        chart
            .draw_series(std::iter::once(Circle::new(
                (cfg.table.base_x_cm, cfg.table.base_y_cm),
                7,
                BLACK.filled(),
            )))
            .map_err(&e)?
            .label("arm base")
            .legend(|(x, y)| Circle::new((x + 6, y), 5, BLACK.filled()));
        finish(&mut chart, out)
    })
}

/// Achieved tip positions around the target (like the SIFT paper's Fig. 7).
pub fn draw_repeatability(
    target_cm: [f64; 2],
    achieved_cm: &[[f64; 3]],
    mean_error_cm: f64,
    out: &Path,
) -> Result<(), PlotError> {
    init_fonts()?;
    let e = draw_err(out);
    let r = achieved_cm
        .iter()
        .map(|a| (a[0] - target_cm[0]).abs().max((a[1] - target_cm[1]).abs()))
        .fold(0.5, f64::max)
        * 1.3;
    render(out, (620, 620), |root| {
        root.fill(&WHITE).map_err(&e)?;
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!(
                    "Repeatability at ({:.1}, {:.1}) cm: {} moves, mean error {:.2} cm",
                    target_cm[0],
                    target_cm[1],
                    achieved_cm.len(),
                    mean_error_cm
                ),
                ("sans-serif", 16),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(
                target_cm[0] - r..target_cm[0] + r,
                target_cm[1] - r..target_cm[1] + r,
            )
            .map_err(&e)?;
        chart
            .configure_mesh()
            .x_desc("x (cm)")
            .y_desc("y (cm)")
            .draw()
            .map_err(&e)?;
        chart
            .draw_series(
                achieved_cm
                    .iter()
                    .map(|a| Circle::new((a[0], a[1]), 5, BLUE.filled())),
            )
            .map_err(&e)?
            .label("achieved tip position")
            .legend(|(x, y)| Circle::new((x + 6, y), 5, BLUE.filled()));
        chart
            .draw_series(std::iter::once(Cross::new(
                (target_cm[0], target_cm[1]),
                9,
                RED.stroke_width(3),
            )))
            .map_err(&e)?
            .label("target")
            .legend(|(x, y)| Cross::new((x + 6, y), 5, RED.stroke_width(2)));
        finish(&mut chart, out)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bars(n: usize) -> Vec<TimingBar> {
        (0..n)
            .map(|i| TimingBar {
                label: (i + 1).to_string(),
                recognition_s: 0.004 + 0.001 * i as f64,
                picking_s: 9.0 + (i % 3) as f64,
                placing_s: 7.5,
                other_s: if i == 4 { 0.0 } else { 2.0 },
                lower_bound_s: None,
            })
            .collect()
    }

    /// The lower bound is a black line across each bar that has one, and
    /// the legend names it.
    #[test]
    fn timing_chart_draws_each_cycles_lower_bound() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/plot-test");
        std::fs::create_dir_all(&dir).expect("folder");
        let plain = bars(6);
        let mut bounded = plain.clone();
        for b in bounded.iter_mut().step_by(2) {
            b.lower_bound_s = Some(8.0);
        }
        let (p0, p1) = (dir.join("timings-plain.png"), dir.join("timings-bound.png"));
        draw_timing_bars(&plain, "plain", &p0).expect("draws");
        draw_timing_bars(&bounded, "bound", &p1).expect("draws");
        let (a, b) = (
            image::open(&p0).expect("a PNG").to_rgb8(),
            image::open(&p1).expect("a PNG").to_rgb8(),
        );
        // three lines of about 0.9 of a bar (31 px) by 3 px, and the legend's key
        let more = count(&b, BLACK) as i64 - count(&a, BLACK) as i64;
        assert!(more > 3 * 25 * 3, "black pixels added: {more}");
    }

    fn count(img: &image::RgbImage, col: RGBColor) -> usize {
        img.pixels()
            .filter(|p| p.0 == [col.0, col.1, col.2])
            .count()
    }

    /// Renders `timings.png` from fake rows (kept in the target folder to
    /// look at) and checks what an operator needs from it is drawn.
    #[test]
    fn timing_chart_shows_recognition_and_marks_failures() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/plot-test");
        std::fs::create_dir_all(&dir).expect("folder");
        let b = bars(12);
        let failed: Vec<bool> = (0..12).map(|i| i == 2 || i == 7).collect();
        let with = dir.join("timings.png");
        draw_cycle_timings(&b, &failed, "Cycle phases (test)", &with).expect("draws");
        let img = image::open(&with).expect("a PNG").to_rgb8();
        // each of the 12 recognition segments is at least MIN_RECOGNITION_PX
        // tall and the bar's width (23 px of 34), though 4 ms against 20 s
        let rec = count(&img, RGBColor(40, 90, 200));
        assert!(
            rec >= 12 * MIN_RECOGNITION_PX as usize * 20,
            "recognition pixels {rec}"
        );
        // failures are drawn in red; with none failed there is no red at all
        let red_with = count(&img, RED);
        assert!(red_with > 100, "red pixels {red_with}");
        let without = dir.join("timings-none-failed.png");
        draw_timing_bars(&b, "Cycle phases (test)", &without).expect("draws");
        let img2 = image::open(&without).expect("a PNG").to_rgb8();
        let red_without = count(&img2, RED);
        // the legend's red cross and caption stay; the bars' crosses and FAIL go
        assert!(red_without < red_with, "{red_without} vs {red_with}");
        // the legend stands beside the chart: nothing of a bar's colours in
        // the right-hand strip beyond the legend's own keys
        let w = img.width();
        let picking = RGBColor(230, 150, 60);
        let in_strip = (w - 200..w)
            .flat_map(|x| (0..img.height()).map(move |y| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0 == [picking.0, picking.1, picking.2])
            .count();
        assert!(
            in_strip <= 15 * 15,
            "bar colour in the legend strip: {in_strip}"
        );
    }

    #[test]
    fn a_picture_that_cannot_be_written_is_one_line_with_the_os_reason() {
        let out = Path::new("/nonexistent/dir/timings.png");
        let e = draw_timing_bars(&bars(2), "t", out).expect_err("no folder");
        let msg = e.to_string();
        assert_eq!(
            msg,
            "/nonexistent/dir/timings.png: cannot write: No such file or directory (os error 2)"
        );
    }
}
