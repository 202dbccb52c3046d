//! `saltecs compare <OUT> <REF>`: how far each of the paper's distributions
//! in one run lies from the same distribution in a reference run, by the
//! two-sample Kolmogorov-Smirnov distance and its p-value. Each run's
//! samples start at its own statistics start (run.json), or at `--from`, and
//! end at `--until` (the same run against itself in two windows tells whether
//! its distributions have settled).

use std::fmt::Write as _;
use std::path::Path;

use super::fit::kolmogorov_sf;
use super::{Table, read_table};
use crate::probes::{IMPACT, LIFT_OFF, probe_label};
use saltecs_components::scenario::default_probe_heights;

/// The two-sample KS distance `D = sup |F_a - F_b|` and its asymptotic p-value
/// (Kolmogorov distribution at `(sqrt(ne) + 0.12 + 0.11 / sqrt(ne)) D`,
/// `ne = n_a n_b / (n_a + n_b)`); `None` when a sample is empty.
pub fn ks_two_sample(a: &[f64], b: &[f64]) -> Option<(f64, f64)> {
    let mut a: Vec<f64> = a.iter().copied().filter(|x| x.is_finite()).collect();
    let mut b: Vec<f64> = b.iter().copied().filter(|x| x.is_finite()).collect();
    if a.is_empty() || b.is_empty() {
        return None;
    }
    a.sort_by(f64::total_cmp);
    b.sort_by(f64::total_cmp);
    let (na, nb) = (a.len() as f64, b.len() as f64);
    let (mut i, mut j, mut d) = (0usize, 0usize, 0.0f64);
    while i < a.len() && j < b.len() {
        let x = a[i].min(b[j]);
        while i < a.len() && a[i] <= x {
            i += 1;
        }
        while j < b.len() && b[j] <= x {
            j += 1;
        }
        d = d.max((i as f64 / na - j as f64 / nb).abs());
    }
    let ne = na * nb / (na + nb);
    let lambda = (ne.sqrt() + 0.12 + 0.11 / ne.sqrt()) * d;
    Some((d, kolmogorov_sf(lambda)))
}

/// One distribution compared between two runs.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    /// e.g. `impact_speed`, `u`, `ascending_v_star`.
    pub quantity: String,
    /// e.g. `events/crossing`, `probes/z_4mm`.
    pub source: String,
    pub n: usize,
    pub n_ref: usize,
    pub mean: f64,
    pub mean_ref: f64,
    pub ks_d: f64,
    pub ks_p: f64,
}

/// A run's tables and its statistics window [s].
struct Run {
    events: Table,
    probes: Table,
    start_s: f64,
    end_s: f64,
}

/// The time window of a run's samples [s]: `from` (default: run.json's
/// statistics start, else 0) up to, not including, `until` (default: the end).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Window {
    pub from: Option<f64>,
    pub until: Option<f64>,
}

fn load(out: &Path, w: Window) -> Result<Run, String> {
    let from = w.from;
    let start = from.unwrap_or_else(|| {
        std::fs::read_to_string(out.join("run.json"))
            .ok()
            .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
            .and_then(|v| v.get("statistics_start_s").and_then(|t| t.as_f64()))
            .unwrap_or(0.0)
    });
    Ok(Run {
        events: read_table(&out.join("events"))?,
        probes: read_table(&out.join("probes"))?,
        start_s: start,
        end_s: w.until.unwrap_or(f64::INFINITY),
    })
}

/// Rows of `t` from the run's start on whose categorical `col` equals `value` (and `col2` equals `value2`).
fn select(t: &Table, start: f64, end: f64, filters: &[(&str, &str)]) -> Vec<usize> {
    let time = t.f64("time_s").unwrap_or(&[]);
    t.rows_from(start)
        .into_iter()
        .filter(|&i| time.get(i).is_none_or(|&ti| ti < end))
        .filter(|&i| filters.iter().all(|(c, v)| t.cat(c).is_some_and(|cat| cat.value(i) == *v)))
        .collect()
}

/// The samples of one distribution in a run.
fn samples(r: &Run, quantity: &str, source: &str) -> Vec<f64> {
    if let Some(method) = source.strip_prefix("events/") {
        let (kind, col) = match quantity {
            "impact_speed" => (IMPACT, "speed_m_s"),
            "lift_off_speed" => (LIFT_OFF, "speed_m_s"),
            "impact_angle" => (IMPACT, "angle_deg"),
            _ => (LIFT_OFF, "angle_deg"),
        };
        let rows = select(&r.events, r.start_s, r.end_s, &[("method", method), ("kind", kind)]);
        return r.events.gather(col, &rows);
    }
    let probe = source.strip_prefix("probes/").unwrap_or(source);
    let rows = select(&r.probes, r.start_s, r.end_s, &[("probe", probe)]);
    match quantity {
        "u" => r.probes.gather("u_m_s", &rows),
        "v" => r.probes.gather("v_m_s", &rows),
        _ => {
            // Ascending grains, v / mean(v): Eq. (43)'s variable.
            let up: Vec<f64> = r.probes.gather("v_m_s", &rows).into_iter().filter(|v| *v > 0.0).collect();
            let m = up.iter().sum::<f64>() / up.len().max(1) as f64;
            up.into_iter().map(|v| v / m).collect()
        }
    }
}

/// Compares every distribution of `out` with `reference`.
pub fn compare(out: &Path, window: Window, reference: &Path, ref_window: Window) -> Result<Vec<Comparison>, String> {
    let (a, b) = (load(out, window)?, load(reference, ref_window)?);
    let mut probes: Vec<String> = default_probe_heights().into_iter().map(probe_label).collect();
    if let Some(c) = a.probes.cat("probe") {
        for v in &c.values {
            if !probes.contains(v) {
                probes.push(v.clone());
            }
        }
    }
    let mut list: Vec<(String, String)> = Vec::new();
    for method in ["crossing", "snapshot"] {
        for q in ["impact_speed", "lift_off_speed", "impact_angle", "lift_off_angle"] {
            list.push((q.into(), format!("events/{method}")));
        }
    }
    for p in &probes {
        for q in ["u", "v", "ascending_v_star"] {
            list.push((q.into(), format!("probes/{p}")));
        }
    }
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len().max(1) as f64;
    Ok(list
        .into_iter()
        .filter_map(|(q, s)| {
            let (xa, xb) = (samples(&a, &q, &s), samples(&b, &q, &s));
            let (d, p) = ks_two_sample(&xa, &xb)?;
            Some(Comparison {
                quantity: q,
                source: s,
                n: xa.len(),
                n_ref: xb.len(),
                mean: mean(&xa),
                mean_ref: mean(&xb),
                ks_d: d,
                ks_p: p,
            })
        })
        .collect())
}

/// The comparison as a Markdown table.
pub fn markdown(rows: &[Comparison], name: &str, ref_name: &str) -> String {
    let mut s = format!(
        "| quantity | source | n ({name}) | n ({ref_name}) | mean ({name}) | mean ({ref_name}) | KS D | KS p |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.4} | {:.4} | {:.4} | {:.3e} |",
            r.quantity, r.source, r.n, r.n_ref, r.mean, r.mean_ref, r.ks_d, r.ks_p
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_sample_ks_is_zero_for_equal_samples_and_one_for_disjoint() {
        let a: Vec<f64> = (0..100).map(|i| i as f64).collect();
        let (d, p) = ks_two_sample(&a, &a).unwrap();
        assert_eq!(d, 0.0);
        assert!(p > 0.99);
        let b: Vec<f64> = (0..100).map(|i| 1000.0 + i as f64).collect();
        let (d, p) = ks_two_sample(&a, &b).unwrap();
        assert_eq!(d, 1.0);
        assert!(p < 1e-20);
        // Shifted by a tenth of the range: D = 0.1 exactly.
        let c: Vec<f64> = (0..100).map(|i| i as f64 + 10.0).collect();
        assert!((ks_two_sample(&a, &c).unwrap().0 - 0.1).abs() < 1e-12);
        assert!(ks_two_sample(&a, &[]).is_none());
    }
}
