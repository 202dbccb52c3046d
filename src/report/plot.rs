//! PNG charts of the report: density histograms with fitted curves, and the
//! q_v(z) profile on a log axis.
//!
//! Text needs a font registered with plotters' ab_glyph backend
//! ([`ensure_font`]); without one every chart is still drawn, with its frame,
//! bars and curves but no titles, tick labels or legends (plotters fails on
//! any text it cannot render, so text is skipped rather than attempted).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use super::fit::Histogram;

/// The font family name the charts ask for.
const FAMILY: &str = "sans-serif";

/// Where a font is looked for, after the `SALTECS_FONT` environment variable.
pub const FONT_CANDIDATES: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers the first readable, valid font of `SALTECS_FONT`,
/// [`FONT_CANDIDATES`] once per process; returns its path, or None when no
/// font could be registered (charts are then drawn without text).
pub fn ensure_font() -> Option<PathBuf> {
    static FONT: OnceLock<Option<PathBuf>> = OnceLock::new();
    FONT.get_or_init(|| {
        let env = std::env::var_os("SALTECS_FONT").map(PathBuf::from);
        for path in env.into_iter().chain(FONT_CANDIDATES.iter().map(PathBuf::from)) {
            let Ok(bytes) = std::fs::read(&path) else { continue };
            // register_font wants 'static bytes; one font per process, so leaking is bounded.
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            if register_font(FAMILY, FontStyle::Normal, bytes).is_ok() {
                return Some(path);
            }
        }
        None
    })
    .clone()
}

/// A histogram to draw: the first of a panel is filled, later ones outlined.
#[derive(Clone, Debug)]
pub struct HistSeries {
    pub label: String,
    pub hist: Histogram,
}

/// A curve (x, y) in the panel's units.
#[derive(Clone, Debug)]
pub struct CurveSeries {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

/// One chart of histograms and curves.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    pub title: String,
    /// Axis descriptions, with units.
    pub x_label: String,
    pub y_label: String,
    pub hists: Vec<HistSeries>,
    pub curves: Vec<CurveSeries>,
}

const PALETTE: [RGBColor; 5] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
const CURVE_COLOURS: [RGBColor; 4] = [RGBColor(214, 39, 40), BLACK, RGBColor(23, 190, 207), RGBColor(188, 189, 34)];

fn err(path: &Path, e: impl std::fmt::Display) -> String {
    format!("drawing `{}`: {e}", path.display())
}

/// Draws the panels side by side into a PNG of `size` pixels.
pub fn draw_panels(path: &Path, size: (u32, u32), panels: &[Panel], text: bool) -> Result<(), String> {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(path, e))?;
    let areas = root.split_evenly((1, panels.len().max(1)));
    for (panel, area) in panels.iter().zip(&areas) {
        draw_panel(area, panel, text).map_err(|e| err(path, e))?;
    }
    root.present().map_err(|e| err(path, e))
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
    text: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (mut x0, mut x1, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    for h in &panel.hists {
        if let (Some(a), Some(b)) = (h.hist.edges.first(), h.hist.edges.last()) {
            x0 = x0.min(*a);
            x1 = x1.max(*b);
        }
        y1 = h.hist.density.iter().fold(y1, |m, d| m.max(*d));
    }
    for c in &panel.curves {
        for &(x, y) in &c.points {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y1 = y1.max(y);
            }
        }
    }
    if !(x0.is_finite() && x1 > x0) {
        (x0, x1) = (0.0, 1.0);
    }
    if y1 <= 0.0 || !y1.is_finite() {
        y1 = 1.0;
    }
    let mut builder = ChartBuilder::on(area);
    builder.margin(12);
    if text {
        builder.caption(&panel.title, (FAMILY, 18)).x_label_area_size(42).y_label_area_size(62);
    }
    let mut chart = builder.build_cartesian_2d(x0..x1, 0.0..y1 * 1.08)?;
    if text {
        chart
            .configure_mesh()
            .x_desc(panel.x_label.as_str())
            .y_desc(panel.y_label.as_str())
            .label_style((FAMILY, 14))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;
    } else {
        chart.draw_series(std::iter::once(Rectangle::new([(x0, 0.0), (x1, y1 * 1.08)], BLACK.stroke_width(1))))?;
    }
    for (k, h) in panel.hists.iter().enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        let hist = &h.hist;
        let series = if k == 0 {
            chart.draw_series((0..hist.bins()).map(|i| {
                Rectangle::new([(hist.edges[i], 0.0), (hist.edges[i + 1], hist.density[i])], colour.mix(0.45).filled())
            }))?
        } else {
            // Later histograms as step outlines so the first stays visible underneath.
            let mut steps = Vec::with_capacity(2 * hist.bins() + 2);
            steps.push((hist.edges[0], 0.0));
            for i in 0..hist.bins() {
                steps.push((hist.edges[i], hist.density[i]));
                steps.push((hist.edges[i + 1], hist.density[i]));
            }
            steps.push((hist.edges[hist.bins()], 0.0));
            chart.draw_series(LineSeries::new(steps, colour.stroke_width(2)))?
        };
        if text {
            series
                .label(h.label.as_str())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.filled()));
        }
    }
    for (k, c) in panel.curves.iter().enumerate() {
        let colour = CURVE_COLOURS[k % CURVE_COLOURS.len()];
        let pts: Vec<(f64, f64)> = c.points.iter().copied().filter(|(x, y)| x.is_finite() && y.is_finite()).collect();
        let series = chart.draw_series(LineSeries::new(pts, colour.stroke_width(2)))?;
        if text {
            series
                .label(c.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], colour.stroke_width(2)));
        }
    }
    if text && !(panel.hists.is_empty() && panel.curves.is_empty()) {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FAMILY, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    Ok(())
}

/// Draws the q_v(z) profile: measured points (q_v [kg/(m^2 s)] on a log x axis,
/// z [m] on y) and the fitted line, into an 800 x 600 PNG.
pub fn draw_profile(
    path: &Path,
    title: &str,
    points: &[(f64, f64)],
    fit: Option<(&str, Vec<(f64, f64)>)>,
    text: bool,
) -> Result<(), String> {
    let root = BitMapBackend::new(path, (800, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(path, e))?;
    let all = points.iter().chain(fit.iter().flat_map(|f| f.1.iter()));
    let (mut q0, mut q1, mut z1) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    for &(q, z) in all.filter(|(q, z)| *q > 0.0 && q.is_finite() && z.is_finite()) {
        q0 = q0.min(q);
        q1 = q1.max(q);
        z1 = z1.max(z);
    }
    if !(q0.is_finite() && q1 > q0) {
        (q0, q1) = if q0.is_finite() { (q0 / 10.0, q0 * 10.0) } else { (1e-3, 1.0) };
    }
    if z1 <= 0.0 {
        z1 = 1.0;
    }
    let mut builder = ChartBuilder::on(&root);
    builder.margin(12);
    if text {
        builder.caption(title, (FAMILY, 18)).x_label_area_size(42).y_label_area_size(62);
    }
    let mut chart =
        builder.build_cartesian_2d((q0 / 1.5..q1 * 1.5).log_scale(), 0.0..z1 * 1.05).map_err(|e| err(path, e))?;
    if text {
        chart
            .configure_mesh()
            .x_desc("upward mass flux of ascending grains q_v [kg/(m^2 s)]")
            .x_label_formatter(&|q| format!("{q:.0e}"))
            .y_desc("height above the bed z [m]")
            .label_style((FAMILY, 14))
            .draw()
            .map_err(|e| err(path, e))?;
    } else {
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(q0 / 1.5, 0.0), (q1 * 1.5, z1 * 1.05)],
                BLACK.stroke_width(1),
            )))
            .map_err(|e| err(path, e))?;
    }
    let blue = PALETTE[0];
    let s = chart
        .draw_series(points.iter().filter(|(q, _)| *q > 0.0).map(|&(q, z)| Circle::new((q, z), 3, blue.filled())))
        .map_err(|e| err(path, e))?;
    if text {
        s.label("profiles, averaged over windows").legend(move |(x, y)| Circle::new((x + 7, y), 3, blue.filled()));
    }
    if let Some((label, line)) = fit {
        let red = CURVE_COLOURS[0];
        let s = chart.draw_series(LineSeries::new(line, red.stroke_width(2))).map_err(|e| err(path, e))?;
        if text {
            s.label(label).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], red.stroke_width(2)));
        }
    }
    if text {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FAMILY, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(path, e))?;
    }
    root.present().map_err(|e| err(path, e))
}
