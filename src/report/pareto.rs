//! `saltecs report` on a sweep folder: the Pareto charts (cost, CPU time,
//! against error, one labelled point per variant) and a table that marks the
//! variants no other variant beats on both cost and error.

use std::fs;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::plot::ensure_font;
use crate::sweep::{Axis, SweepSummary, VariantResult, axis_points, markdown, read_summary, short_name};

const FAMILY: &str = "sans-serif";

/// What a sweep report produced.
#[derive(Clone, Debug)]
pub struct SweepReport {
    pub variants: usize,
    pub report_dir: PathBuf,
    pub plots: Vec<PathBuf>,
}

/// One error measure of the charts.
struct Measure {
    file: &'static str,
    title: &'static str,
    y_label: &'static str,
    value: fn(&VariantResult) -> f64,
}

const MEASURES: [Measure; 3] = [
    Measure {
        file: "pareto_ks.png",
        title: "Distributions: largest KS distance to the reference",
        y_label: "KS D (max over distributions)",
        value: |r| r.ks_max,
    },
    Measure {
        file: "pareto_flux.png",
        title: "Total mass flux: relative error",
        y_label: "|flux - flux_ref| / flux_ref",
        value: |r| r.flux_rel_error.abs(),
    },
    Measure {
        file: "pareto_restitution.png",
        title: "Restitution one collision gives (wall)",
        y_label: "|e - e_ref|",
        value: |r| r.restitution_wall_error.abs(),
    },
];

/// Indices of the points no other point beats on both cost and error (ties kept).
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<usize> {
    (0..points.len())
        .filter(|&i| {
            let (ci, ei) = points[i];
            ci.is_finite()
                && ei.is_finite()
                && !points.iter().enumerate().any(|(j, &(cj, ej))| {
                    j != i && cj.is_finite() && ej.is_finite() && cj <= ci && ej <= ei && (cj < ci || ej < ei)
                })
        })
        .collect()
}

/// Draws the charts and `report.md` of the sweep in `dir` into `dir/report/`.
pub fn sweep_report(dir: &Path) -> Result<SweepReport, String> {
    let s = read_summary(dir)?;
    let report_dir = dir.join("report");
    fs::create_dir_all(&report_dir).map_err(|e| format!("cannot create `{}`: {e}", report_dir.display()))?;
    let text = ensure_font().is_some();
    let mut plots = Vec::new();
    let mut md = markdown(&s);
    md.push_str("\n## Pareto fronts (cheapest for its error)\n\n");
    for m in &MEASURES {
        let ok: Vec<&VariantResult> = s.results.iter().filter(|r| r.error.is_none() && !r.is_reference).collect();
        let points: Vec<(f64, f64)> = ok.iter().map(|r| (r.cost_s(), (m.value)(r))).collect();
        let front = pareto_front(&points);
        let names: Vec<String> = front.iter().map(|&i| format!("`{}`", ok[i].variant.label)).collect();
        md.push_str(&format!("- {}: {}\n", m.title, if names.is_empty() { "-".into() } else { names.join(", ") }));
        let path = report_dir.join(m.file);
        draw(&path, &s, m, text)?;
        plots.push(path);
    }
    md.push_str("\nThe reference itself has error 0 by definition and is drawn as a square at the bottom edge.\n");
    if !s.groups.is_empty() {
        md.push_str(
            "\n## Over the copies\n\n`pareto_copies_ks.png` and `pareto_copies_flux.png`: one point per variant at its \
             mean CPU time, its mean KS max against the reference's first copy (bars: +- one sd over the copies; \
             grey band: the noise floor, the reference's other copies, mean +- sd) and its flux change against \
             the reference (bars: +- twice the combined standard error).\n",
        );
        for (file, ks) in [("pareto_copies_ks.png", true), ("pareto_copies_flux.png", false)] {
            let path = report_dir.join(file);
            draw_groups(&path, &s, ks, text)?;
            plots.push(path);
        }
    }
    fs::write(report_dir.join("report.md"), md).map_err(|e| format!("cannot write report.md: {e}"))?;
    Ok(SweepReport { variants: s.results.len(), report_dir, plots })
}

/// The label on a chart: for each `--vary`, the fields [`shown_fields`] picks
/// at this variant's point of it.
fn short_label(s: &SweepSummary, r: &VariantResult) -> String {
    let at = axis_points(&s.axes, r.variant.group_index());
    let parts: Vec<String> = s
        .axes
        .iter()
        .zip(at)
        .flat_map(|(a, k)| {
            shown_fields(a, k).into_iter().map(move |f| format!("{}={}", short_name(&a.fields[f]), a.points[k][f]))
        })
        .collect();
    if parts.is_empty() { r.variant.label.clone() } else { parts.join(", ") }
}

/// Which fields of an axis label its point `k`: the first alone where its
/// values tell the points apart (zipped fields follow it, as the substeps
/// follow the particle step); otherwise the fields where point `k` differs
/// from the axis's most common value of that field (the first field where it
/// differs in none), so that one-knob-at-a-time sweeps get distinct labels.
fn shown_fields(a: &Axis, k: usize) -> Vec<usize> {
    let column = |f: usize| a.points.iter().map(move |p| p[f].as_str());
    let firsts: Vec<&str> = column(0).collect();
    let distinct = firsts.iter().enumerate().all(|(i, v)| !firsts[..i].contains(v));
    if distinct {
        return vec![0];
    }
    let mode = |f: usize| {
        let vals: Vec<&str> = column(f).collect();
        // Ties go to the value seen first.
        vals.iter()
            .copied()
            .max_by_key(|v| {
                (vals.iter().filter(|w| *w == v).count(), std::cmp::Reverse(vals.iter().position(|w| w == v)))
            })
            .unwrap_or("")
    };
    let differs: Vec<usize> = (0..a.fields.len()).filter(|&f| a.points[k][f] != mode(f)).collect();
    if differs.is_empty() { vec![0] } else { differs }
}

fn draw(path: &Path, s: &SweepSummary, m: &Measure, text: bool) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| format!("drawing `{}`: {e}", path.display());
    let pts: Vec<(String, f64, f64, bool)> = s
        .results
        .iter()
        .filter(|r| r.error.is_none())
        .map(|r| {
            (
                format!("{} ({:.0} s)", short_label(s, r), r.cost_s()),
                r.cost_s(),
                if r.is_reference { 0.0 } else { (m.value)(r) },
                r.is_reference,
            )
        })
        .filter(|p| p.1.is_finite() && p.1 > 0.0 && p.2.is_finite())
        .collect();
    let (mut x1, mut y1) = (0.0f64, 0.0f64);
    for p in &pts {
        x1 = x1.max(p.1);
        y1 = y1.max(p.2);
    }
    if x1 <= 0.0 {
        x1 = 1.0;
    }
    // Linear from 0: the costs of a sweep span a factor of a few, where a
    // log axis would show no tick labels; room on the right for the labels.
    let (x0, x1) = (0.0, x1 * 1.35);
    let y1 = if y1 > 0.0 { y1 * 1.15 } else { 1.0 };
    let root = BitMapBackend::new(path, (900, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut b = ChartBuilder::on(&root);
    b.margin(16);
    if text {
        b.caption(m.title, (FAMILY, 20)).x_label_area_size(46).y_label_area_size(70);
    }
    let mut chart = b.build_cartesian_2d(x0..x1, 0.0..y1).map_err(|e| err(&e))?;
    if text {
        chart
            .configure_mesh()
            .x_desc("CPU time per variant [s]")
            .y_desc(m.y_label)
            .label_style((FAMILY, 14))
            .draw()
            .map_err(|e| err(&e))?;
    }
    let blue = RGBColor(31, 119, 180);
    for (label, x, y, is_ref) in &pts {
        if *is_ref {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(*x - x1 * 0.006, 0.0), (*x + x1 * 0.006, y1 * 0.015)],
                    RGBColor(214, 39, 40).filled(),
                )))
                .map_err(|e| err(&e))?;
        } else {
            chart.draw_series(std::iter::once(Circle::new((*x, *y), 5, blue.filled()))).map_err(|e| err(&e))?;
        }
        if text {
            // A label that would run past the right edge (the costliest
            // variants, with long labels) ends at its point instead; about 6 px
            // per character at this size, over the ~800 px of the plot.
            let width = label.chars().count() as f64 * 6.2 / 800.0 * (x1 - x0);
            let right = *x + x1 * 0.01;
            let lx = if right + width > x1 { (*x - x1 * 0.01 - width).max(x0) } else { right };
            chart
                .draw_series(std::iter::once(Text::new(label.clone(), (lx, *y + y1 * 0.02), (FAMILY, 13))))
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))
}

/// The variants over their copies: KS max (`ks`) or the flux change, with
/// their uncertainty, and the noise floor of KS.
fn draw_groups(path: &Path, s: &SweepSummary, ks: bool, text: bool) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| format!("drawing `{}`: {e}", path.display());
    // (label, cost, value, bar half-width, is reference)
    let pts: Vec<(String, f64, f64, f64, bool)> = s
        .groups
        .iter()
        .filter(|g| g.copies_ok > 0 && g.cpu_s.mean.is_finite())
        .map(|g| {
            let (v, bar) = if ks {
                (g.ks_max.mean, g.ks_max.sd)
            } else {
                (100.0 * g.flux_rel_change, 100.0 * g.flux_rel_change_2se)
            };
            (
                format!("{} ({:.0} s)", g.label, g.cpu_s.mean),
                g.cpu_s.mean,
                v,
                if bar.is_finite() { bar } else { 0.0 },
                g.is_reference,
            )
        })
        .filter(|p| p.2.is_finite())
        .collect();
    let noise = s.groups.iter().find(|g| g.is_reference).map(|g| g.ks_max).filter(|n| n.mean.is_finite());
    let x1 = pts.iter().map(|p| p.1).fold(0.0f64, f64::max).max(1e-9) * 1.35;
    let hi = pts.iter().map(|p| p.2 + p.3).fold(0.0f64, f64::max);
    let lo = pts.iter().map(|p| p.2 - p.3).fold(0.0f64, f64::min);
    let pad = 0.12 * (hi - lo).max(1e-9);
    let (y0, y1) = if ks { (0.0, hi + pad) } else { (lo - pad, hi + pad) };
    let root = BitMapBackend::new(path, (900, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut b = ChartBuilder::on(&root);
    b.margin(16);
    let title =
        if ks { "Distributions over the copies: KS max to the reference" } else { "Total mass flux over the copies" };
    if text {
        b.caption(title, (FAMILY, 20)).x_label_area_size(46).y_label_area_size(70);
    }
    let mut chart = b.build_cartesian_2d(0.0..x1, y0..y1).map_err(|e| err(&e))?;
    if text {
        chart
            .configure_mesh()
            .x_desc("mean CPU time per copy [s]")
            .y_desc(if ks { "KS D (max over distributions)" } else { "flux change against the reference [%]" })
            .label_style((FAMILY, 14))
            .draw()
            .map_err(|e| err(&e))?;
    }
    if let (true, Some(n)) = (ks, noise) {
        let sd = if n.sd.is_finite() { n.sd } else { 0.0 };
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(0.0, (n.mean - sd).max(0.0)), (x1, n.mean + sd)],
                RGBColor(220, 220, 220).filled(),
            )))
            .map_err(|e| err(&e))?;
    }
    if !ks {
        chart.draw_series(LineSeries::new([(0.0, 0.0), (x1, 0.0)], BLACK.stroke_width(1))).map_err(|e| err(&e))?;
    }
    let (blue, red) = (RGBColor(31, 119, 180), RGBColor(214, 39, 40));
    for (label, x, y, bar, is_ref) in &pts {
        let c = if *is_ref { red } else { blue };
        chart
            .draw_series(std::iter::once(PathElement::new([(*x, y - bar), (*x, y + bar)], c.stroke_width(2))))
            .map_err(|e| err(&e))?;
        chart.draw_series(std::iter::once(Circle::new((*x, *y), 5, c.filled()))).map_err(|e| err(&e))?;
        if text {
            let width = label.chars().count() as f64 * 6.2 / 800.0 * x1;
            let right = *x + x1 * 0.01;
            let lx = if right + width > x1 { (*x - x1 * 0.01 - width).max(0.0) } else { right };
            chart
                .draw_series(std::iter::once(Text::new(label.clone(), (lx, *y + (y1 - y0) * 0.02), (FAMILY, 13))))
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    use super::{pareto_front, shown_fields};
    use crate::sweep::Axis;

    fn axis(fields: &[&str], points: &[&[&str]]) -> Axis {
        Axis {
            fields: fields.iter().map(|f| f.to_string()).collect(),
            points: points.iter().map(|p| p.iter().map(|v| v.to_string()).collect()).collect(),
        }
    }

    #[test]
    fn a_zipped_axis_is_labelled_by_its_first_field_when_that_tells_its_points_apart() {
        let a = axis(&["time.particle_step_s", "time.substeps_per_gas_step"], &[&["1e-6", "20"], &["2e-6", "10"]]);
        assert_eq!((shown_fields(&a, 0), shown_fields(&a, 1)), (vec![0], vec![0]));
    }

    #[test]
    fn a_one_knob_at_a_time_axis_is_labelled_by_what_each_point_changes() {
        // The switches sweep: Magnus on, or the rough wall, from the smooth, no-Magnus default.
        let a =
            axis(&["physics.magnus", "bottom_wall"], &[&["false", "Smooth"], &["true", "Smooth"], &["false", "Rough"]]);
        let labels: Vec<Vec<usize>> = (0..3).map(|k| shown_fields(&a, k)).collect();
        assert_eq!(labels, vec![vec![0], vec![0], vec![1]]);
        // Three knobs, each moved alone, then all together: every point's label differs.
        let b = axis(
            &["outer", "sweeps", "tol"],
            &[&["2", "2", "1e-3"], &["1", "2", "1e-3"], &["2", "1", "1e-3"], &["2", "2", "1e-5"], &["4", "4", "1e-5"]],
        );
        let shown: Vec<Vec<(usize, &str)>> =
            (0..5).map(|k| shown_fields(&b, k).into_iter().map(|f| (f, b.points[k][f].as_str())).collect()).collect();
        assert_eq!(shown[0], vec![(0, "2")]);
        assert_eq!(shown[2], vec![(1, "1")]);
        assert_eq!(shown[4], vec![(0, "4"), (1, "4"), (2, "1e-5")]);
        for i in 0..5 {
            for j in 0..i {
                assert_ne!(shown[i], shown[j], "points {i} and {j} get one label");
            }
        }
    }

    #[test]
    fn the_front_keeps_only_undominated_points() {
        // (cost, error): 1 is beaten by 0 on both; 3 is the cheapest; NaN never on the front.
        let p = [(2.0, 0.1), (3.0, 0.2), (1.0, 0.5), (0.5, 0.9), (f64::NAN, 0.0), (2.0, 0.1)];
        assert_eq!(pareto_front(&p), vec![0, 2, 3, 5]);
    }
}
