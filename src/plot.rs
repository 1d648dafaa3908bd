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

/// Draw the legend in the upper right and write the picture.
fn finish<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    root: &DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    out: &Path,
) -> Result<(), PlotError> {
    let e = draw_err(out);
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(&e)?;
    root.present().map_err(&e)?;
    Ok(())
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
    let root = BitMapBackend::new(out, (w, h)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let mut chart = ChartBuilder::on(&root)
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
    finish(&mut chart, &root, out)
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
}

/// Stacked bars of each cycle's phase times (like the SIFT paper's Fig. 6).
pub fn draw_timing_bars(bars: &[TimingBar], title: &str, out: &Path) -> Result<(), PlotError> {
    init_fonts()?;
    let e = draw_err(out);
    let n = bars.len().max(1);
    let w = (160 + 28 * n).clamp(640, 2400) as u32;
    let root = BitMapBackend::new(out, (w, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let ymax = bars
        .iter()
        .map(|b| b.recognition_s + b.picking_s + b.placing_s + b.other_s)
        .fold(1.0, f64::max)
        * 1.15;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..n as f64, 0.0..ymax)
        .map_err(&e)?;
    chart
        .configure_mesh()
        .x_desc("cycle")
        .y_desc("time (s)")
        .x_labels(n.min(25))
        .x_label_formatter(&|x| format!("{}", (*x as usize) + 1))
        .draw()
        .map_err(&e)?;
    let colours = [
        ("object recognition", RGBColor(90, 140, 220)),
        ("picking", RGBColor(230, 150, 60)),
        ("placing", RGBColor(100, 180, 100)),
        ("confirmations, homing", RGBColor(180, 180, 180)),
    ];
    for (k, (name, col)) in colours.iter().enumerate() {
        let col = *col;
        let rects: Vec<_> = bars
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let parts = [b.recognition_s, b.picking_s, b.placing_s, b.other_s];
                let y0: f64 = parts[..k].iter().sum();
                let y1 = y0 + parts[k];
                Rectangle::new([(i as f64 + 0.15, y0), (i as f64 + 0.85, y1)], col.filled())
            })
            .collect();
        chart
            .draw_series(rects)
            .map_err(&e)?
            .label(*name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], col.filled()));
    }
    finish(&mut chart, &root, out)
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
    let root = BitMapBackend::new(out, (820, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let mut chart = ChartBuilder::on(&root)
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
    finish(&mut chart, &root, out)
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
    let root = BitMapBackend::new(out, (620, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(&e)?;
    let mut chart = ChartBuilder::on(&root)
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
    finish(&mut chart, &root, out)
}
