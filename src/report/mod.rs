//! `saltecs report <OUT>`: fits the paper's distributions to a run's output
//! and writes `OUT/report/` (report.md, fits.parquet and PNG figures named
//! after the paper's).
//!
//! Inputs are the run's Parquet tables (`events/`, `probes/`, `profiles/`,
//! `timeseries/`, each a folder of parts) and `run.json`. Any table may be
//! missing or empty; its distributions are then reported as "no samples".
//! Only rows with `time_s >= start` are used; see [`StartSource`].
//!
//! The fitting itself is in [`fit`] (pure functions), the drawing in [`plot`].

pub mod compare;
pub mod fit;
pub mod pareto;
pub mod plot;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, Float64Array, RecordBatch, StringArray, UInt64Array};
use arrow::compute::cast;
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;

use crate::probes::{IMPACT, LIFT_OFF};
use fit::{Histogram, Model};
use plot::{CurveSeries, HistSeries, Panel};

/// Eq. (25) is fitted above this height [m], as in the paper's Fig. 16.
pub const QV_FIT_MIN_Z_M: f64 = 0.02;
/// Grain diameter [m] used when run.json does not give one (the paper's 0.33 mm).
pub const DEFAULT_GRAIN_DIAMETER_M: f64 = 0.33e-3;
/// Probe heights above the bed [m] when run.json does not list them (the paper's 4, 20 and 80 mm).
pub const DEFAULT_PROBE_HEIGHTS_M: [f64; 3] = [0.004, 0.02, 0.08];
/// Event methods in order of preference for the figures.
pub const EVENT_METHODS: [&str; 2] = ["crossing", "snapshot"];

/// One fitted distribution: a row of `fits.parquet`.
#[derive(Clone, Debug, PartialEq)]
pub struct Fit {
    /// "impact_speed", "lift_off_speed", "impact_angle", "lift_off_angle",
    /// "ascending_v_star", "v", "u" or "q_v_decay".
    pub quantity: String,
    /// "events/crossing", "events/snapshot", "probes/<name>" or "profiles".
    pub source: String,
    /// Nominal probe height above the bed [m], for probe fits.
    pub z_probe_m: Option<f64>,
    /// "lognormal_eq20", "exponential_eq21", "halfnormal_eq43", "normal" or "exponential_eq25".
    pub model: String,
    /// Samples (or, for q_v_decay, height bins) used.
    pub n: u64,
    /// Parameter names carry their units as a suffix (e.g. "B_m_s", "A_deg").
    pub p1_name: String,
    pub p1: f64,
    pub p1_se: f64,
    pub p2_name: Option<String>,
    pub p2: Option<f64>,
    pub p2_se: Option<f64>,
    /// Histogram R^2 (for q_v_decay: R^2 of ln q_v).
    pub r2: f64,
    /// Kolmogorov-Smirnov D and asymptotic p (None for q_v_decay).
    pub ks_d: Option<f64>,
    pub ks_p: Option<f64>,
    /// Sample mean and sample sd (n - 1) of the fitted values; NaN for q_v_decay.
    pub mean: f64,
    pub std: f64,
    /// Adjusted Fisher-Pearson G1 of the fitted values; None for q_v_decay.
    pub skewness: Option<f64>,
}

/// Where the statistics start time came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StartSource {
    /// `--from` on the command line.
    Cli,
    /// run.json `statistics_start_s`: the time the steady state was detected.
    RunJson,
    /// run.json has `statistics_start_s: null`: the steady state was never detected; 0 is used.
    NeverSteady,
    /// No run.json or no `statistics_start_s` in it; 0 is used.
    Default,
}

impl StartSource {
    pub fn describe(self) -> &'static str {
        match self {
            StartSource::Cli => "given with --from",
            StartSource::RunJson => "run.json statistics_start_s (the time the run detected its steady state)",
            StartSource::NeverSteady => {
                "run.json statistics_start_s is null: the run never detected a steady state, so all samples from \
                 t = 0 are used and the transient is included"
            }
            StartSource::Default => {
                "run.json is missing or has no statistics_start_s, so all samples from t = 0 are used"
            }
        }
    }
}

/// The time-series columns a report averages over its statistics window.
pub const SERIES_MEANS: [&str; 3] = ["flux_kg_m_s", "airborne", "bed_surface_m"];

/// Options of [`run_report_with`].
#[derive(Clone, Debug)]
pub struct ReportOptions {
    /// Statistics start [s]; None: run.json's statistics_start_s, else 0.
    pub from: Option<f64>,
    /// Draw text (titles, labels, legends) when a font is found; false draws
    /// the charts without text, as when no font exists.
    pub draw_text: bool,
}

impl Default for ReportOptions {
    fn default() -> Self {
        ReportOptions { from: None, draw_text: true }
    }
}

/// What a report produced.
#[derive(Clone, Debug)]
pub struct ReportSummary {
    pub name: String,
    /// `OUT/report`.
    pub report_dir: PathBuf,
    /// Only rows with time_s >= start_s were used [s].
    pub start_s: f64,
    pub start_source: StartSource,
    pub fits: Vec<Fit>,
    /// Means over the statistics window of the time series' [`SERIES_MEANS`] columns.
    pub series_means: std::collections::BTreeMap<String, f64>,
    /// Distributions that had no samples, as "quantity (source)".
    pub no_samples: Vec<String>,
    /// PNG files written.
    pub plots: Vec<PathBuf>,
    /// The font the charts' text used; None: drawn without text.
    pub font: Option<PathBuf>,
}

/// Builds the report of the run folder `out` into `out/report/`, taking
/// samples from `from` seconds on (None: run.json's statistics_start_s, else 0).
pub fn run_report(out: &Path, from: Option<f64>) -> Result<ReportSummary, String> {
    run_report_with(out, &ReportOptions { from, ..ReportOptions::default() })
}

/// A categorical (dictionary) column: one code per row into `values`.
#[derive(Clone, Debug, Default)]
pub struct Categorical {
    pub codes: Vec<u32>,
    pub values: Vec<String>,
}

impl Categorical {
    fn intern(&mut self, s: &str) -> u32 {
        // Kind columns hold a handful of values: a linear search is enough.
        match self.values.iter().position(|v| v == s) {
            Some(i) => i as u32,
            None => {
                self.values.push(s.to_string());
                (self.values.len() - 1) as u32
            }
        }
    }

    pub fn value(&self, row: usize) -> &str {
        &self.values[self.codes[row] as usize]
    }
}

/// A table read from a folder of Parquet parts: numeric columns as f64 (nulls
/// as NaN; counters and booleans converted), string and dictionary columns as
/// [`Categorical`].
#[derive(Clone, Debug, Default)]
pub struct Table {
    /// False when the folder does not exist.
    pub present: bool,
    pub parts: usize,
    pub rows: usize,
    pub num: BTreeMap<String, Vec<f64>>,
    pub cat: BTreeMap<String, Categorical>,
}

impl Table {
    pub fn f64(&self, name: &str) -> Option<&[f64]> {
        self.num.get(name).map(|v| v.as_slice())
    }

    pub fn cat(&self, name: &str) -> Option<&Categorical> {
        self.cat.get(name)
    }

    /// Rows with time_s >= start (all rows when the table has no time_s).
    pub fn rows_from(&self, start: f64) -> Vec<usize> {
        match self.f64("time_s") {
            Some(t) => (0..self.rows).filter(|&i| t[i] >= start).collect(),
            None => (0..self.rows).collect(),
        }
    }

    /// Values of a numeric column at the given rows (empty when the column is missing).
    pub fn gather(&self, name: &str, rows: &[usize]) -> Vec<f64> {
        match self.f64(name) {
            Some(c) => rows.iter().map(|&i| c[i]).collect(),
            None => Vec::new(),
        }
    }
}

/// Reads every `*.parquet` part of a table folder (names starting with '.'
/// are parts being written and are skipped). A missing folder is an empty,
/// absent table; an unreadable part is an error.
pub fn read_table(dir: &Path) -> Result<Table, String> {
    let mut table = Table { present: dir.is_dir(), ..Table::default() };
    if !table.present {
        return Ok(table);
    }
    let mut parts: Vec<PathBuf> = fs::read_dir(dir)
        .map_err(|e| format!("cannot list `{}`: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            !name.starts_with('.') && name.ends_with(".parquet") && p.is_file()
        })
        .collect();
    parts.sort();
    for part in &parts {
        let err = |e: &dyn std::fmt::Display| format!("reading `{}`: {e}", part.display());
        let file = fs::File::open(part).map_err(|e| err(&e))?;
        let reader =
            ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| err(&e))?.build().map_err(|e| err(&e))?;
        for batch in reader {
            let batch = batch.map_err(|e| err(&e))?;
            append_batch(&mut table, &batch).map_err(|e| err(&e))?;
        }
        table.parts += 1;
    }
    Ok(table)
}

fn append_batch(table: &mut Table, batch: &RecordBatch) -> Result<(), arrow::error::ArrowError> {
    let before = table.rows;
    for (field, col) in batch.schema().fields().iter().zip(batch.columns()) {
        let name = field.name().clone();
        match field.data_type() {
            DataType::Dictionary(_, _) | DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View => {
                let strings = cast(col, &DataType::Utf8)?;
                let strings = strings.as_any().downcast_ref::<StringArray>().expect("cast to Utf8 gives a StringArray");
                let c = table.cat.entry(name).or_default();
                pad_cat(c, before);
                for i in 0..strings.len() {
                    let code = c.intern(if strings.is_null(i) { "" } else { strings.value(i) });
                    c.codes.push(code);
                }
            }
            _ => {
                // Columns that do not convert to f64 (none in the contract) are skipped.
                let Ok(values) = cast(col, &DataType::Float64) else { continue };
                let values =
                    values.as_any().downcast_ref::<Float64Array>().expect("cast to Float64 gives Float64Array");
                let c = table.num.entry(name).or_default();
                c.resize(before, f64::NAN);
                c.extend((0..values.len()).map(|i| if values.is_null(i) { f64::NAN } else { values.value(i) }));
            }
        }
    }
    table.rows += batch.num_rows();
    // A column absent from this part stays aligned with the rows.
    for c in table.num.values_mut() {
        c.resize(table.rows, f64::NAN);
    }
    for c in table.cat.values_mut() {
        pad_cat(c, table.rows);
    }
    Ok(())
}

fn pad_cat(c: &mut Categorical, rows: usize) {
    if c.codes.len() < rows {
        let empty = c.intern("");
        c.codes.resize(rows, empty);
    }
}

/// The parts of run.json the report uses.
#[derive(Clone, Debug, Default)]
struct RunInfo {
    found: bool,
    name: String,
    /// Outer None: key missing; Some(None): null.
    statistics_start_s: Option<Option<f64>>,
    grain_diameter_m: Option<f64>,
    probe_heights_m: Vec<f64>,
}

fn read_run_json(out: &Path) -> RunInfo {
    let fallback_name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let Some(v) =
        fs::read_to_string(out.join("run.json")).ok().and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
    else {
        return RunInfo {
            name: fallback_name,
            probe_heights_m: DEFAULT_PROBE_HEIGHTS_M.to_vec(),
            ..RunInfo::default()
        };
    };
    RunInfo {
        found: true,
        name: v.get("name").and_then(|n| n.as_str()).map(str::to_string).unwrap_or(fallback_name),
        statistics_start_s: v.get("statistics_start_s").map(|s| s.as_f64()),
        grain_diameter_m: v.get("grain_diameter_m").and_then(|d| d.as_f64()).filter(|d| *d > 0.0),
        probe_heights_m: v
            .get("probe_heights_m")
            .and_then(|a| a.as_array())
            .map(|a| a.iter().filter_map(|z| z.as_f64()).collect())
            .unwrap_or_else(|| DEFAULT_PROBE_HEIGHTS_M.to_vec()),
    }
}

/// Which model a sample is fitted with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    LogNormal,
    Exponential,
    Normal,
    /// Half-normal fit of v*, tested against Eq. (43) itself.
    Eq43,
}

/// A sample's fit with what its figure needs.
struct SampleFit {
    fit: Fit,
    /// The values fitted (finite, inside the model's support).
    x: Vec<f64>,
    hist: Histogram,
    model: Model,
}

/// Fits `values` with `kind`; None when there are too few (usable) samples.
/// `extra` is p2 for Eq. (43): the mean ascending v [m/s] and its se.
fn fit_sample(
    quantity: &str,
    source: &str,
    z_probe_m: Option<f64>,
    kind: Kind,
    values: &[f64],
    units: &str,
    extra: Option<(f64, f64)>,
) -> Option<SampleFit> {
    // The values inside the model's support, so fit, histogram and tests see the same sample.
    let x: Vec<f64> = values
        .iter()
        .copied()
        .filter(|v| {
            v.is_finite()
                && match kind {
                    Kind::LogNormal => *v > 0.0,
                    Kind::Exponential | Kind::Eq43 => *v >= 0.0,
                    Kind::Normal => true,
                }
        })
        .collect();
    let suffix = if units.is_empty() { String::new() } else { format!("_{units}") };
    let (model_name, model, test_model, p1_name, p1, p1_se, p2) = match kind {
        Kind::LogNormal => {
            let f = fit::fit_lognormal(&x)?;
            let m = f.model();
            ("lognormal_eq20", m, m, "A".to_string(), f.a, f.a_se, Some((format!("B{suffix}"), f.b, f.b_se)))
        }
        Kind::Exponential => {
            let f = fit::fit_exponential(&x)?;
            let m = f.model();
            ("exponential_eq21", m, m, format!("A{suffix}"), f.a, f.a_se, None)
        }
        Kind::Normal => {
            let f = fit::fit_normal(&x)?;
            let m = f.model();
            let p2 = Some((format!("sd{suffix}"), f.sd, f.sd_se));
            ("normal", m, m, format!("mean{suffix}"), f.mean, f.mean_se, p2)
        }
        Kind::Eq43 => {
            let f = fit::fit_halfnormal(&x)?;
            let p2 = extra.map(|(m, se)| ("mean_v_up_m_s".to_string(), m, se));
            ("halfnormal_eq43", f.model(), Model::eq43(), "sigma".to_string(), f.sigma, f.sigma_se, p2)
        }
    };
    let hist = fit::histogram_fd(&x)?;
    let r2 = fit::r2_histogram(&hist, |v| test_model.cdf(v));
    let ks = fit::ks_test(&x, |v| test_model.cdf(v));
    let mom = fit::moments(&x)?;
    let fit = Fit {
        quantity: quantity.to_string(),
        source: source.to_string(),
        z_probe_m,
        model: model_name.to_string(),
        n: x.len() as u64,
        p1_name,
        p1,
        p1_se,
        p2_name: p2.as_ref().map(|p| p.0.clone()),
        p2: p2.as_ref().map(|p| p.1),
        p2_se: p2.as_ref().map(|p| p.2),
        r2,
        ks_d: ks.map(|k| k.d),
        ks_p: ks.map(|k| k.p),
        mean: mom.mean,
        std: mom.sd,
        skewness: Some(mom.skewness).filter(|s| s.is_finite()),
    };
    // The figure's curve: the fitted model (Eq. 43 itself for v*).
    Some(SampleFit { fit, x, hist, model: if kind == Kind::Eq43 { test_model } else { model } })
}

/// (x, pdf(x)) over the histogram's range.
fn curve(model: &Model, hist: &Histogram, points: usize) -> Vec<(f64, f64)> {
    let (a, b) = (hist.edges[0], *hist.edges.last().expect("histogram has edges"));
    (0..=points)
        .map(|i| {
            let x = a + (b - a) * i as f64 / points as f64;
            (x, model.pdf(x))
        })
        .collect()
}

/// One probe: its name, nominal height [m] and the rows used.
struct Probe {
    name: String,
    z_m: f64,
    rows: Vec<usize>,
}

fn probe_name(z_m: f64) -> String {
    crate::probes::probe_label(z_m)
}

/// Collects the probes found in the table (grouped by the `probe` column) and
/// those run.json names but that have no rows, sorted by height.
fn probes(table: &Table, rows: &[usize], heights: &[f64]) -> Vec<Probe> {
    let mut found: Vec<Probe> = Vec::new();
    if let Some(cat) = table.cat("probe") {
        let z = table.f64("z_probe_m");
        for &r in rows {
            let name = cat.value(r);
            let idx = match found.iter().position(|p| p.name == name) {
                Some(i) => i,
                None => {
                    found.push(Probe { name: name.to_string(), z_m: f64::NAN, rows: Vec::new() });
                    found.len() - 1
                }
            };
            let p = &mut found[idx];
            if p.z_m.is_nan() {
                p.z_m = z.map(|z| z[r]).unwrap_or(f64::NAN);
            }
            p.rows.push(r);
        }
    }
    for &h in heights {
        if !found.iter().any(|p| (p.z_m - h).abs() < 1e-7) {
            found.push(Probe { name: probe_name(h), z_m: h, rows: Vec::new() });
        }
    }
    found.sort_by(|a, b| a.z_m.total_cmp(&b.z_m));
    found
}

/// The height profile of q_v averaged over windows: (z [m], q_v [kg/(m^2 s)]).
fn averaged_qv_profile(table: &Table, rows: &[usize]) -> Vec<(f64, f64)> {
    let z = table.gather("z_above_bed_m", rows);
    let q = table.gather("q_v_up_kg_m2_s", rows);
    if z.is_empty() || q.is_empty() {
        return Vec::new();
    }
    let y = table.gather("y_m", rows);
    let w = table.gather("samples", rows);
    // Bins are fixed either in y or in height above the bed; group by whichever
    // of the two takes fewer distinct values over the windows (the fixed grid).
    let key = |v: f64| (v * 1e9).round() as i64;
    let distinct = |c: &[f64]| {
        let mut k: Vec<i64> = c.iter().filter(|v| v.is_finite()).map(|v| key(*v)).collect();
        k.sort_unstable();
        k.dedup();
        k.len()
    };
    let by_y = !y.is_empty() && distinct(&y) < distinct(&z);
    let mut groups: BTreeMap<i64, (f64, f64, f64)> = BTreeMap::new(); // sum w, sum w z, sum w q
    for i in 0..z.len() {
        if !(z[i].is_finite() && q[i].is_finite()) {
            continue;
        }
        let g = if by_y { y[i] } else { z[i] };
        if !g.is_finite() {
            continue;
        }
        // Windows weigh by their sampling instants; a missing count weighs 1.
        let wi = w.get(i).copied().filter(|w| w.is_finite() && *w > 0.0).unwrap_or(1.0);
        let e = groups.entry(key(g)).or_insert((0.0, 0.0, 0.0));
        e.0 += wi;
        e.1 += wi * z[i];
        e.2 += wi * q[i];
    }
    groups.values().map(|(w, wz, wq)| (wz / w, wq / w)).collect()
}

/// Formats a number with about 4 significant digits.
fn num(x: f64) -> String {
    if !x.is_finite() {
        return if x.is_nan() { "n/a".into() } else { format!("{x}") };
    }
    if x == 0.0 {
        return "0".into();
    }
    let a = x.abs();
    if (1e-3..1e5).contains(&a) {
        let decimals = (3 - a.log10().floor() as i32).max(0) as usize;
        format!("{x:.decimals$}")
    } else {
        format!("{x:.3e}")
    }
}

fn opt_num(x: Option<f64>) -> String {
    x.map(num).unwrap_or_else(|| "n/a".into())
}

/// Builds the report with explicit options; see [`run_report`].
pub fn run_report_with(out: &Path, opts: &ReportOptions) -> Result<ReportSummary, String> {
    let g = Gathered::load(out, opts)?;
    let mut c = Collected::default();
    // The sections run in the order report.md lists them, so fits.parquet,
    // the "Files" list and "No samples for" keep that order too.
    let (events_md, event_counts) = events_section(&g, &mut c)?;
    let (probes_md, probe_counts) = probes_section(&g, &mut c)?;
    let (profiles_md, windows, bins) = profiles_section(&g, &mut c)?;

    let mut md = samples_text(&g, &event_counts, &probe_counts, windows, bins);
    md.push_str(&method_text(g.font.as_deref(), opts.draw_text));
    let _ = writeln!(md, "\n## Impact and lift-off (events)\n");
    md.push_str(&events_md);
    md.push_str(&probes_md);
    md.push_str(&profiles_md);
    md.push_str(&files_text(&c));

    let md_path = g.report_dir.join("report.md");
    fs::write(&md_path, md).map_err(|e| format!("writing `{}`: {e}", md_path.display()))?;
    write_fits(&g.report_dir.join("fits.parquet"), &c.fits)?;
    let Gathered { info, report_dir, start_s, start_source, series_means, font, .. } = g;
    let Collected { fits, no_samples, plots } = c;
    Ok(ReportSummary {
        name: info.name,
        report_dir,
        start_s,
        start_source,
        fits,
        series_means,
        no_samples,
        plots,
        font,
    })
}

/// What every section of a report reads: run.json, the four tables with
/// their rows inside the statistics window, and where the report goes.
struct Gathered {
    out: PathBuf,
    info: RunInfo,
    start_s: f64,
    start_source: StartSource,
    /// Grain diameter [m]: run.json's, else [`DEFAULT_GRAIN_DIAMETER_M`].
    d_p: f64,
    report_dir: PathBuf,
    font: Option<PathBuf>,
    /// Draw the charts' text (a font was found and text was asked for).
    text: bool,
    events: Table,
    probes: Table,
    profiles: Table,
    timeseries: Table,
    ev_rows: Vec<usize>,
    pr_rows: Vec<usize>,
    pf_rows: Vec<usize>,
    ts_rows: Vec<usize>,
    /// Means over the statistics window of the time series' [`SERIES_MEANS`] columns.
    series_means: BTreeMap<String, f64>,
}

impl Gathered {
    /// Reads run.json and the tables of the run folder `out`, settles the
    /// statistics start and creates `out/report/`.
    fn load(out: &Path, opts: &ReportOptions) -> Result<Gathered, String> {
        if !out.is_dir() {
            return Err(format!("`{}` is not a run output folder", out.display()));
        }
        let info = read_run_json(out);
        let (start_s, start_source) = match (opts.from, info.statistics_start_s) {
            (Some(f), _) if f.is_finite() => (f, StartSource::Cli),
            (Some(f), _) => return Err(format!("--from must be a finite number of seconds, got {f}")),
            (None, Some(Some(s))) => (s, StartSource::RunJson),
            (None, Some(None)) => (0.0, StartSource::NeverSteady),
            (None, None) => (0.0, StartSource::Default),
        };
        let d_p = info.grain_diameter_m.unwrap_or(DEFAULT_GRAIN_DIAMETER_M);
        let report_dir = out.join("report");
        fs::create_dir_all(&report_dir).map_err(|e| format!("cannot create `{}`: {e}", report_dir.display()))?;
        let font = if opts.draw_text { plot::ensure_font() } else { None };
        let text = font.is_some();

        let events = read_table(&out.join("events"))?;
        let probes = read_table(&out.join("probes"))?;
        let profiles = read_table(&out.join("profiles"))?;
        let timeseries = read_table(&out.join("timeseries"))?;
        let ev_rows = events.rows_from(start_s);
        let pr_rows = probes.rows_from(start_s);
        let pf_rows = profiles.rows_from(start_s);
        let ts_rows = timeseries.rows_from(start_s);
        // Means of the time series over the statistics window (NaN without rows).
        let series_means = SERIES_MEANS
            .iter()
            .map(|c| {
                let v: Vec<f64> = timeseries.gather(c, &ts_rows).into_iter().filter(|v| v.is_finite()).collect();
                (c.to_string(), if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 })
            })
            .collect();
        Ok(Gathered {
            out: out.to_path_buf(),
            info,
            start_s,
            start_source,
            d_p,
            report_dir,
            font,
            text,
            events,
            probes,
            profiles,
            timeseries,
            ev_rows,
            pr_rows,
            pf_rows,
            ts_rows,
            series_means,
        })
    }
}

/// What the sections add to as they go: the rows of fits.parquet, the
/// distributions without samples and the PNG files written.
#[derive(Default)]
struct Collected {
    fits: Vec<Fit>,
    no_samples: Vec<String>,
    plots: Vec<PathBuf>,
}

/// (event method, impacts, lift-offs) for the "Samples" section.
type EventCounts = Vec<(String, usize, usize)>;

/// (probe, z [m], grains, ascending grains) for the "Samples" section.
type ProbeCounts = Vec<(String, f64, usize, usize)>;

/// The event figures, in report order.
const EVENT_QUANTITIES: [EventQuantity; 4] = [
    EventQuantity {
        quantity: "impact_speed",
        figure_no: "Fig. 6",
        heading: "resultant impact speed",
        figure: "fig06_impact_speed.png",
        kind: Kind::LogNormal,
        units: "m_s",
        x_label: "resultant impact speed u_I [m/s]",
        density_units: "s/m",
    },
    EventQuantity {
        quantity: "lift_off_speed",
        figure_no: "Fig. 7",
        heading: "resultant lift-off speed",
        figure: "fig07_lift_off_speed.png",
        kind: Kind::LogNormal,
        units: "m_s",
        x_label: "resultant lift-off speed u_L [m/s]",
        density_units: "s/m",
    },
    EventQuantity {
        quantity: "impact_angle",
        figure_no: "Fig. 9",
        heading: "impact angle",
        figure: "fig09_impact_angle.png",
        kind: Kind::Exponential,
        units: "deg",
        x_label: "impact angle alpha_I from the horizontal [deg]",
        density_units: "1/deg",
    },
    EventQuantity {
        quantity: "lift_off_angle",
        figure_no: "Fig. 10",
        heading: "lift-off angle",
        figure: "fig10_lift_off_angle.png",
        kind: Kind::Exponential,
        units: "deg",
        x_label: "lift-off angle alpha_L from the horizontal [deg]",
        density_units: "1/deg",
    },
];

/// Impact and lift-off speed and angle, per event method: fits them, draws
/// Figs. 6, 7, 9 and 10 and returns the section's text (under its "##"
/// heading) with (method, impacts, lift-offs) for the "Samples" section.
fn events_section(g: &Gathered, c: &mut Collected) -> Result<(String, EventCounts), String> {
    let events = &g.events;
    let mut methods: Vec<String> = EVENT_METHODS.iter().map(|s| s.to_string()).collect();
    if let Some(cat) = events.cat("method") {
        for v in &cat.values {
            if !v.is_empty() && !methods.contains(v) {
                methods.push(v.clone());
            }
        }
    }
    let speed = events.f64("speed_m_s");
    let angle = events.f64("angle_deg");
    let select = |method: &str, kind: &str| -> Vec<usize> {
        match (events.cat("method"), events.cat("kind")) {
            (Some(m), Some(k)) => {
                g.ev_rows.iter().copied().filter(|&r| m.value(r) == method && k.value(r) == kind).collect()
            }
            _ => Vec::new(),
        }
    };
    let mut event_counts: EventCounts = Vec::new();
    let mut event_rows_by: BTreeMap<(String, String), Vec<usize>> = BTreeMap::new();
    for m in &methods {
        let imp = select(m, IMPACT);
        let lift = select(m, LIFT_OFF);
        event_counts.push((m.clone(), imp.len(), lift.len()));
        event_rows_by.insert((m.clone(), IMPACT.into()), imp);
        event_rows_by.insert((m.clone(), LIFT_OFF.into()), lift);
    }
    let mut sections = String::new();
    for eq in &EVENT_QUANTITIES {
        let EventQuantity { quantity, heading, kind, units, .. } = *eq;
        let ev_kind = if quantity.starts_with(IMPACT) { IMPACT } else { LIFT_OFF };
        let col = if quantity.ends_with("speed") { speed } else { angle };
        let mut by_method: Vec<(String, SampleFit)> = Vec::new();
        let mut table_rows: Vec<String> = Vec::new();
        for m in &methods {
            let source = format!("events/{m}");
            let rows = &event_rows_by[&(m.clone(), ev_kind.to_string())];
            let values: Vec<f64> = col.map(|col| rows.iter().map(|&r| col[r]).collect()).unwrap_or_default();
            match fit_sample(quantity, &source, None, kind, &values, units, None) {
                Some(sf) => {
                    table_rows.push(fit_table_row(&sf.fit, None));
                    c.fits.push(sf.fit.clone());
                    by_method.push((m.clone(), sf));
                }
                None => {
                    // The two contract methods are always listed; others only when present.
                    if EVENT_METHODS.contains(&m.as_str()) || !values.is_empty() {
                        table_rows.push(no_samples_row(&source, None, values.len()));
                        c.no_samples.push(format!("{quantity} ({source})"));
                    }
                }
            }
        }
        let model_text = match kind {
            Kind::LogNormal => {
                "log-normal, Eq. (20): P(u) = exp(-(ln u - ln B)^2 / (2 A^2)) / (sqrt(2 pi) A u); \
                 ln B = mean(ln u), A = population sd of ln u; B [m/s] with se by the delta method"
            }
            _ => "exponential, Eq. (21): P(a) = exp(-a/A) / A; A = mean [deg], se = A / sqrt(n)",
        };
        let _ = writeln!(sections, "\n### {heading}\n\nModel: {model_text}.\n");
        sections.push_str(&fit_table_header());
        for r in &table_rows {
            sections.push_str(r);
        }
        sections.push_str(&event_figure(g, eq, &by_method, &mut c.plots)?);
    }
    Ok((sections, event_counts))
}

/// Draws one event figure: the first method's histogram and fit (crossing if
/// present, else snapshot), with the second one's overlaid on the same bins.
/// Returns its line of report.md.
fn event_figure(
    g: &Gathered,
    eq: &EventQuantity,
    by_method: &[(String, SampleFit)],
    plots: &mut Vec<PathBuf>,
) -> Result<String, String> {
    let EventQuantity { figure_no, heading, figure, kind, x_label, density_units, .. } = *eq;
    let Some((first, sf)) = by_method.first() else {
        return Ok(format!("\n{figure}: not drawn (no samples)\n"));
    };
    let mut hists = vec![HistSeries { label: format!("{first} (n = {})", sf.fit.n), hist: sf.hist.clone() }];
    let mut curves = vec![CurveSeries {
        label: format!("{} fit, {first}: {}", eq_name(kind), params_text(&sf.fit)),
        points: curve(&sf.model, &sf.hist, 300),
    }];
    if let Some((second, sf2)) = by_method.get(1) {
        hists.push(HistSeries {
            label: format!("{second} (n = {})", sf2.fit.n),
            hist: fit::histogram_on(&sf2.x, &sf.hist.edges),
        });
        curves.push(CurveSeries {
            label: format!("{} fit, {second}: {}", eq_name(kind), params_text(&sf2.fit)),
            points: curve(&sf2.model, &sf.hist, 300),
        });
    }
    let panel = Panel {
        title: format!("{figure_no}: {heading}"),
        x_label: x_label.to_string(),
        y_label: format!("probability density [{density_units}]"),
        hists,
        curves,
    };
    let path = g.report_dir.join(figure);
    plot::draw_panels(&path, (800, 600), &[panel], g.text)?;
    plots.push(path);
    Ok(format!("\n![{figure}]({figure})\n"))
}

/// The probes' fit tables and figure panels, filled probe by probe.
#[derive(Default)]
struct ProbeFits {
    u_table: String,
    v_table: String,
    vs_table: String,
    skew_table: String,
    u_panels: Vec<Panel>,
    v_panels: Vec<Panel>,
    up_panels: Vec<Panel>,
    vs_hists: Vec<HistSeries>,
    counts: ProbeCounts,
}

/// u, v and v* at each probe height: fits them, draws Figs. 12, 14, 17 and
/// 19 and returns the three sections' text with the probes' sample counts.
fn probes_section(g: &Gathered, c: &mut Collected) -> Result<(String, ProbeCounts), String> {
    let mut pf = ProbeFits::default();
    for p in &probes(&g.probes, &g.pr_rows, &g.info.probe_heights_m) {
        fit_probe(g, p, &mut pf, c);
    }
    let ProbeFits { u_table, v_table, vs_table, skew_table, u_panels, v_panels, up_panels, vs_hists, counts } = pf;
    let panel_size = |k: usize| ((400 * k as u32).max(800), 500);
    let probe_fig = |name: &str, panels: Vec<Panel>, plots: &mut Vec<PathBuf>| -> Result<String, String> {
        if panels.is_empty() {
            return Ok(format!("\n{name}: not drawn (no samples)\n"));
        }
        let path = g.report_dir.join(name);
        plot::draw_panels(&path, panel_size(panels.len()), &panels, g.text)?;
        plots.push(path);
        Ok(format!("\n![{name}]({name})\n"))
    };
    let fig12 = probe_fig("fig12_u_at_heights.png", u_panels, &mut c.plots)?;
    let fig14 = probe_fig("fig14_v_at_heights.png", v_panels, &mut c.plots)?;
    let fig17 = probe_fig("fig17_ascending_v.png", up_panels, &mut c.plots)?;
    let fig19 = v_star_figure(g, vs_hists, &mut c.plots)?;

    let mut md = String::new();
    let _ =
        writeln!(md, "\n## Horizontal velocity u at the probes\n\nNormal fit (MLE mean and population sd [m/s]):\n");
    md.push_str(&fit_table_header());
    md.push_str(&u_table);
    let _ = writeln!(
        md,
        "\nSkewness of u (positive at 4 mm in the paper, nearly symmetric higher up):\n\n\
         | source | z [m] | n | mean [m/s] | sd [m/s] | skewness G1 |\n| --- | --- | --- | --- | --- | --- |"
    );
    md.push_str(&skew_table);
    md.push_str(&fig12);
    let _ = writeln!(md, "\n## Vertical velocity v at the probes\n\nNormal fit (MLE mean and population sd [m/s]):\n");
    md.push_str(&fit_table_header());
    md.push_str(&v_table);
    md.push_str(&fig14);
    let _ = writeln!(
        md,
        "\n## Ascending grains: v* = v / mean(v), Eq. (43)\n\nsigma is the fitted half-normal scale (Eq. 43: {:.4}); \
         mean_v_up_m_s is mean(v) of the ascending grains; R^2 and KS against Eq. (43):\n",
        fit::EQ43_SIGMA
    );
    md.push_str(&fit_table_header());
    md.push_str(&vs_table);
    md.push_str(&fig17);
    md.push_str(&fig19);
    Ok((md, counts))
}

/// Fits u, v and v* at one probe, adding their table rows and panels to `pf`.
fn fit_probe(g: &Gathered, p: &Probe, pf: &mut ProbeFits, c: &mut Collected) {
    let source = format!("probes/{}", p.name);
    let z = Some(p.z_m).filter(|z| z.is_finite());
    let z_text = z.map(|z| format!("z = {} mm", num(z * 1e3))).unwrap_or_else(|| p.name.clone());
    let u = g.probes.gather("u_m_s", &p.rows);
    let v = g.probes.gather("v_m_s", &p.rows);
    let (v_star, v_up_mean) = fit::nondimensional_ascending(&v);
    pf.counts.push((p.name.clone(), p.z_m, p.rows.len(), v_star.len()));

    match fit_sample("u", &source, z, Kind::Normal, &u, "m_s", None) {
        Some(sf) => {
            pf.u_table.push_str(&fit_table_row(&sf.fit, z));
            let _ = writeln!(
                pf.skew_table,
                "| {source} | {} | {} | {} | {} | {} |",
                opt_num(z),
                sf.fit.n,
                num(sf.fit.mean),
                num(sf.fit.std),
                opt_num(sf.fit.skewness)
            );
            pf.u_panels.push(Panel {
                title: format!("u at {z_text} (n = {}, G1 = {})", sf.fit.n, opt_num(sf.fit.skewness)),
                x_label: "horizontal grain velocity u [m/s]".into(),
                y_label: "probability density [s/m]".into(),
                curves: vec![CurveSeries { label: "normal fit".into(), points: curve(&sf.model, &sf.hist, 300) }],
                hists: vec![HistSeries { label: p.name.clone(), hist: sf.hist.clone() }],
            });
            c.fits.push(sf.fit);
        }
        None => {
            pf.u_table.push_str(&no_samples_row(&source, z, u.len()));
            let _ = writeln!(pf.skew_table, "| {source} | {} | {} | no samples | | |", opt_num(z), u.len());
            c.no_samples.push(format!("u ({source})"));
        }
    }
    match fit_sample("v", &source, z, Kind::Normal, &v, "m_s", None) {
        Some(sf) => {
            pf.v_table.push_str(&fit_table_row(&sf.fit, z));
            pf.v_panels.push(Panel {
                title: format!("v at {z_text} (n = {})", sf.fit.n),
                x_label: "vertical grain velocity v [m/s]".into(),
                y_label: "probability density [s/m]".into(),
                curves: vec![CurveSeries { label: "normal fit".into(), points: curve(&sf.model, &sf.hist, 300) }],
                hists: vec![HistSeries { label: p.name.clone(), hist: sf.hist.clone() }],
            });
            c.fits.push(sf.fit);
        }
        None => {
            pf.v_table.push_str(&no_samples_row(&source, z, v.len()));
            c.no_samples.push(format!("v ({source})"));
        }
    }
    let mean_se = fit::moments(&v_star).map(|m| m.sd * v_up_mean / (m.n as f64).sqrt()).unwrap_or(f64::NAN);
    match fit_sample("ascending_v_star", &source, z, Kind::Eq43, &v_star, "", Some((v_up_mean, mean_se))) {
        Some(sf) => {
            pf.vs_table.push_str(&fit_table_row(&sf.fit, z));
            // Fig. 17: the dimensional v of ascending grains with Eq. (42), f = 2/(pi vbar) exp(-v^2/(pi vbar^2)).
            let up: Vec<f64> = v.iter().copied().filter(|v| v.is_finite() && *v > 0.0).collect();
            if let Some(h) = fit::histogram_fd(&up) {
                let eq42 = Model::HalfNormal { sigma: fit::EQ43_SIGMA * v_up_mean };
                pf.up_panels.push(Panel {
                    title: format!("ascending v at {z_text} (n = {})", up.len()),
                    x_label: "vertical velocity of ascending grains v [m/s]".into(),
                    y_label: "probability density [s/m]".into(),
                    curves: vec![CurveSeries {
                        label: format!("Eq. (42), mean v = {} m/s", num(v_up_mean)),
                        points: curve(&eq42, &h, 300),
                    }],
                    hists: vec![HistSeries { label: p.name.clone(), hist: h }],
                });
            }
            pf.vs_hists.push(HistSeries { label: format!("{z_text} (n = {})", sf.fit.n), hist: sf.hist.clone() });
            c.fits.push(sf.fit);
        }
        None => {
            pf.vs_table.push_str(&no_samples_row(&source, z, v_star.len()));
            c.no_samples.push(format!("ascending_v_star ({source})"));
        }
    }
}

/// Draws Fig. 19, every probe's v* histogram with Eq. (43); returns its line of report.md.
fn v_star_figure(g: &Gathered, vs_hists: Vec<HistSeries>, plots: &mut Vec<PathBuf>) -> Result<String, String> {
    if vs_hists.is_empty() {
        return Ok("\nfig19_v_star_eq43.png: not drawn (no samples)\n".to_string());
    }
    let eq43 = Model::eq43();
    let hi = vs_hists.iter().map(|h| *h.hist.edges.last().expect("edges")).fold(0.0f64, f64::max);
    let points = (0..=300).map(|i| hi * i as f64 / 300.0).map(|x| (x, eq43.pdf(x))).collect();
    let panel = Panel {
        title: "Fig. 19: v* = v / mean(v) of ascending grains, all heights".into(),
        x_label: "non-dimensional vertical velocity v* [-]".into(),
        y_label: "probability density [-]".into(),
        hists: vs_hists,
        curves: vec![CurveSeries { label: "Eq. (43): (2/pi) exp(-v*^2/pi)".into(), points }],
    };
    let path = g.report_dir.join("fig19_v_star_eq43.png");
    plot::draw_panels(&path, (800, 600), &[panel], g.text)?;
    plots.push(path);
    Ok("\n![fig19_v_star_eq43.png](fig19_v_star_eq43.png)\n".to_string())
}

/// The q_v(z) decay of Eq. (25) from the averaged profiles: fits it, draws
/// Fig. 16 and returns the section's text with the number of averaging
/// windows and of height bins, for the "Samples" section.
fn profiles_section(g: &Gathered, c: &mut Collected) -> Result<(String, usize, usize), String> {
    let d_p = g.d_p;
    let profile = averaged_qv_profile(&g.profiles, &g.pf_rows);
    let windows = {
        let mut t: Vec<i64> =
            g.profiles.gather("time_s", &g.pf_rows).iter().map(|t| (t * 1e9).round() as i64).collect();
        t.sort_unstable();
        t.dedup();
        t.len()
    };
    let (pz, pq): (Vec<f64>, Vec<f64>) = profile.iter().copied().unzip();
    let decay = fit::fit_exp_decay(&pz, &pq, d_p, QV_FIT_MIN_Z_M);
    let mut md = String::new();
    let _ = writeln!(md, "\n## Upward mass flux of ascending grains q_v(z), Eq. (25)\n");
    match &decay {
        Some(d) => {
            c.fits.push(Fit {
                quantity: "q_v_decay".into(),
                source: "profiles".into(),
                z_probe_m: None,
                model: "exponential_eq25".into(),
                n: d.n as u64,
                p1_name: "a".into(),
                p1: d.a,
                p1_se: d.a_se,
                p2_name: Some("decay_length_m".into()),
                p2: Some(d.decay_length_m),
                p2_se: Some(d.decay_length_se_m),
                r2: d.r2,
                ks_d: None,
                ks_p: None,
                mean: f64::NAN,
                std: f64::NAN,
                skewness: None,
            });
            let _ = writeln!(
                md,
                "Least squares on ln q_v over {} height bins with z > {} m and q_v > 0 (d_p = {} m):\n\n\
                 | a | decay length d_p/a [m] | q_v0 [kg/(m^2 s)] | R^2 (ln q_v) |\n| --- | --- | --- | --- |\n\
                 | {} ± {} | {} ± {} | {} ± {} | {} |",
                d.n,
                QV_FIT_MIN_Z_M,
                num(d_p),
                num(d.a),
                num(d.a_se),
                num(d.decay_length_m),
                num(d.decay_length_se_m),
                num(d.q0),
                num(d.q0_se),
                num(d.r2)
            );
        }
        None => {
            c.no_samples.push("q_v_decay (profiles)".into());
            let _ = writeln!(
                md,
                "no samples: {} height bins with q_v > 0 above z = {} m (at least 2 needed)",
                profile.iter().filter(|(z, q)| *z > QV_FIT_MIN_Z_M && *q > 0.0).count(),
                QV_FIT_MIN_Z_M
            );
        }
    }
    if profile.iter().any(|(_, q)| *q > 0.0) {
        let pts: Vec<(f64, f64)> = profile.iter().map(|&(z, q)| (q, z)).collect();
        let line = decay.map(|d| {
            let zmax = pz.iter().copied().fold(QV_FIT_MIN_Z_M, f64::max);
            let line: Vec<(f64, f64)> = (0..=100)
                .map(|i| QV_FIT_MIN_Z_M + (zmax - QV_FIT_MIN_Z_M) * i as f64 / 100.0)
                .map(|z| (d.q0 * (-d.a * z / d_p).exp(), z))
                .collect();
            (format!("Eq. (25) fit above {QV_FIT_MIN_Z_M} m: a = {}", num(d.a)), line)
        });
        let path = g.report_dir.join("fig16_q_v_profile.png");
        plot::draw_profile(
            &path,
            "Fig. 16: upward mass flux of ascending grains",
            &pts,
            line.as_ref().map(|(l, v)| (l.as_str(), v.clone())),
            g.text,
        )?;
        c.plots.push(path);
        md.push_str("\n![fig16_q_v_profile.png](fig16_q_v_profile.png)\n");
    } else {
        md.push_str("\nfig16_q_v_profile.png: not drawn (no samples)\n");
    }
    Ok((md, windows, profile.len()))
}

/// The head of report.md: the title, the statistics start and the
/// "Samples" section (tables, event methods, probes, profile windows
/// `windows` and height bins `bins`, and the time series' means).
fn samples_text(
    g: &Gathered,
    event_counts: &[(String, usize, usize)],
    probe_counts: &[(String, f64, usize, usize)],
    windows: usize,
    bins: usize,
) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Report: {}\n", g.info.name);
    let _ = writeln!(md, "Run folder: `{}`\n", g.out.display());
    let _ = writeln!(md, "## Statistics start\n");
    let _ =
        writeln!(md, "Only rows with time_s >= **{} s** are used: {}.\n", num(g.start_s), g.start_source.describe());
    if g.start_source == StartSource::NeverSteady
        && let Some(s) = g.timeseries.f64("steady")
    {
        let steady = s.iter().filter(|v| **v > 0.5).count();
        let _ = writeln!(md, "The time series marks {steady} of {} rows as steady.\n", g.timeseries.rows);
    }
    if !g.info.found {
        let _ = writeln!(md, "run.json was not found or is not valid JSON; defaults are used.\n");
    }
    if g.info.grain_diameter_m.is_none() {
        let _ = writeln!(md, "run.json gives no grain_diameter_m; d_p = {} m is assumed.\n", num(g.d_p));
    }
    let _ = writeln!(md, "## Samples\n");
    let _ = writeln!(md, "| table | parts | rows | rows with time_s >= start |\n| --- | --- | --- | --- |");
    for (name, t, used) in [
        ("events", &g.events, g.ev_rows.len()),
        ("probes", &g.probes, g.pr_rows.len()),
        ("profiles", &g.profiles, g.pf_rows.len()),
        ("timeseries", &g.timeseries, g.ts_rows.len()),
    ] {
        if t.present {
            let _ = writeln!(md, "| {name} | {} | {} | {used} |", t.parts, t.rows);
        } else {
            let _ = writeln!(md, "| {name} | missing | 0 | 0 |");
        }
    }
    let _ = writeln!(md, "\n| event method | impacts | lift-offs |\n| --- | --- | --- |");
    for (m, i, l) in event_counts {
        let _ = writeln!(md, "| {m} | {i} | {l} |");
    }
    let _ = writeln!(md, "\n| probe | z [m] | grains | ascending (v > 0) |\n| --- | --- | --- | --- |");
    for (name, z, n, up) in probe_counts {
        let _ = writeln!(md, "| {name} | {} | {n} | {up} |", num(*z));
    }
    let _ = writeln!(md, "\nProfiles: {windows} averaging windows with time_s >= start, {bins} height bins.");
    if !g.ts_rows.is_empty() {
        let _ = writeln!(
            md,
            "\nTime series over the statistics window: mean horizontal flux {} kg/(m s), mean airborne grains {}, \
             mean bed surface {} m.",
            num(g.series_means["flux_kg_m_s"]),
            num(g.series_means["airborne"]),
            num(g.series_means["bed_surface_m"])
        );
    }
    md
}

/// The "Method" section of report.md: how the fits, R^2, bins and tests are
/// computed, and which font the charts' text used (`font`; None with
/// `draw_text` false: text was turned off, else no font was found).
fn method_text(font: Option<&Path>, draw_text: bool) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "\n## Method\n");
    let _ = writeln!(
        md,
        "- Parameters are maximum-likelihood estimates with asymptotic standard errors (± is one se).\n\
         - R^2 is computed as the paper does, from the histogram: 1 - SS_res/SS_tot over the bins, comparing the \
         histogram density with the fitted density averaged over each bin, (F(b) - F(a))/(b - a).\n\
         - Binning: Freedman-Diaconis, width 2 IQR n^(-1/3) over [min, max] of the sample, clamped to 5..200 bins; \
         the figures use the same bins (the second method in a figure is drawn on the first one's bins).\n\
         - KS: one-sample Kolmogorov-Smirnov D = sup |F_n - F| with the asymptotic p-value of the Kolmogorov \
         distribution, P(K > D sqrt(n)). The parameters were fitted to the same sample, so p is optimistic (too \
         large; a Lilliefors-type correction would lower it); with n in the thousands even small, physically \
         unimportant departures give small p.\n\
         - mean and sd columns are the sample mean and sample standard deviation (divisor n - 1); skewness is the \
         adjusted Fisher-Pearson coefficient G1 = sqrt(n(n-1))/(n-2) m3/m2^1.5.\n\
         - Ascending grains: v* = v / mean(v) over v > 0 at each probe. A half-normal scale sigma is fitted by MLE \
         (sigma^2 = mean(v*^2), se = sigma/sqrt(2n)) and compared with Eq. (43)'s sqrt(pi/2) = {:.4}; R^2 and KS are \
         against Eq. (43) itself, which has no free parameter (v* is scaled by its own sample mean).\n\
         - Events: `snapshot` = grains in the 1 mm band above the bed at each sampling instant (the paper's way); \
         `crossing` = each crossing of the plane 1 mm above the bed (flux-weighted). Figures 6, 7, 9 and 10 show \
         `crossing` when it has samples (else `snapshot`) filled, and the other method as an outline.",
        fit::EQ43_SIGMA
    );
    match font {
        Some(p) => {
            let _ = writeln!(md, "- Chart text uses the font `{}`.", p.display());
        }
        None if !draw_text => {
            let _ = writeln!(md, "- Charts are drawn without text (titles, axis labels and legends), as requested.");
        }
        None => {
            let _ = writeln!(
                md,
                "- No font was found (SALTECS_FONT, {}): charts are drawn without text (no titles, axis labels or \
                 legends). Set SALTECS_FONT to a .ttf file to get them.",
                plot::FONT_CANDIDATES.join(", ")
            );
        }
    }
    md
}

/// The "Files" section closing report.md: fits.parquet, the PNGs written
/// and the distributions that had no samples.
fn files_text(c: &Collected) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "\n## Files\n\n- fits.parquet: one row per fit (the tables above)");
    for p in &c.plots {
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let _ = writeln!(md, "- [{name}]({name})");
    }
    if !c.no_samples.is_empty() {
        let _ = writeln!(md, "\nNo samples for: {}.", c.no_samples.join(", "));
    }
    md
}

/// The figures and fits of the events table.
#[derive(Clone, Copy)]
struct EventQuantity {
    quantity: &'static str,
    /// "Fig. 6" ...
    figure_no: &'static str,
    heading: &'static str,
    figure: &'static str,
    kind: Kind,
    /// Unit suffix of the parameter names.
    units: &'static str,
    x_label: &'static str,
    density_units: &'static str,
}

fn eq_name(kind: Kind) -> &'static str {
    match kind {
        Kind::LogNormal => "Eq. (20)",
        Kind::Exponential => "Eq. (21)",
        Kind::Normal => "normal",
        Kind::Eq43 => "Eq. (43)",
    }
}

/// "A = 0.40, B_m_s = 1.49" for legends.
fn params_text(f: &Fit) -> String {
    let mut s = format!("{} = {}", f.p1_name, num(f.p1));
    if let (Some(n), Some(p)) = (&f.p2_name, f.p2) {
        let _ = write!(s, ", {n} = {}", num(p));
    }
    s
}

fn fit_table_header() -> String {
    "| source | z [m] | n | parameters ± se | R^2 | KS D | KS p |\n| --- | --- | --- | --- | --- | --- | --- |\n".into()
}

fn fit_table_row(f: &Fit, z: Option<f64>) -> String {
    let mut params = format!("{} = {} ± {}", f.p1_name, num(f.p1), num(f.p1_se));
    if let (Some(n), Some(p), Some(se)) = (&f.p2_name, f.p2, f.p2_se) {
        let _ = write!(params, "; {n} = {} ± {}", num(p), num(se));
    }
    format!(
        "| {} | {} | {} | {params} | {} | {} | {} |\n",
        f.source,
        z.map(num).unwrap_or_else(|| "-".into()),
        f.n,
        num(f.r2),
        opt_num(f.ks_d),
        opt_num(f.ks_p)
    )
}

fn no_samples_row(source: &str, z: Option<f64>, n: usize) -> String {
    let what = if n == 0 { "no samples".to_string() } else { format!("no samples: {n} too few to fit") };
    format!("| {source} | {} | {n} | {what} | | | |\n", z.map(num).unwrap_or_else(|| "-".into()))
}

/// The Arrow schema of fits.parquet.
pub fn fits_schema() -> Arc<Schema> {
    Arc::new(Schema::new(vec![
        Field::new("quantity", DataType::Utf8, false),
        Field::new("source", DataType::Utf8, false),
        Field::new("z_probe_m", DataType::Float64, true),
        Field::new("model", DataType::Utf8, false),
        Field::new("n", DataType::UInt64, false),
        Field::new("p1_name", DataType::Utf8, false),
        Field::new("p1", DataType::Float64, false),
        Field::new("p1_se", DataType::Float64, false),
        Field::new("p2_name", DataType::Utf8, true),
        Field::new("p2", DataType::Float64, true),
        Field::new("p2_se", DataType::Float64, true),
        Field::new("r2", DataType::Float64, false),
        Field::new("ks_d", DataType::Float64, true),
        Field::new("ks_p", DataType::Float64, true),
        Field::new("mean", DataType::Float64, false),
        Field::new("std", DataType::Float64, false),
        Field::new("skewness", DataType::Float64, true),
    ]))
}

/// Writes the fits as one zstd Parquet file (temporary name, then rename).
pub fn write_fits(path: &Path, fits: &[Fit]) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| format!("writing `{}`: {e}", path.display());
    let s = |f: fn(&Fit) -> &str| -> ArrayRef { Arc::new(StringArray::from_iter_values(fits.iter().map(f))) };
    let v = |f: fn(&Fit) -> f64| -> ArrayRef { Arc::new(Float64Array::from_iter_values(fits.iter().map(f))) };
    let o = |f: fn(&Fit) -> Option<f64>| -> ArrayRef { Arc::new(Float64Array::from_iter(fits.iter().map(f))) };
    let cols: Vec<ArrayRef> = vec![
        s(|f| &f.quantity),
        s(|f| &f.source),
        o(|f| f.z_probe_m),
        s(|f| &f.model),
        Arc::new(UInt64Array::from_iter_values(fits.iter().map(|f| f.n))),
        s(|f| &f.p1_name),
        v(|f| f.p1),
        v(|f| f.p1_se),
        Arc::new(StringArray::from_iter(fits.iter().map(|f| f.p2_name.as_deref()))),
        o(|f| f.p2),
        o(|f| f.p2_se),
        v(|f| f.r2),
        o(|f| f.ks_d),
        o(|f| f.ks_p),
        v(|f| f.mean),
        v(|f| f.std),
        o(|f| f.skewness),
    ];
    let batch = RecordBatch::try_new(fits_schema(), cols).map_err(|e| err(&e))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).expect("zstd level 3 exists")))
        .build();
    let tmp = path.with_file_name(".fits.parquet.tmp");
    let file = fs::File::create(&tmp).map_err(|e| err(&e))?;
    let mut w = ArrowWriter::try_new(file, fits_schema(), Some(props)).map_err(|e| err(&e))?;
    w.write(&batch).map_err(|e| err(&e))?;
    w.close().map_err(|e| err(&e))?;
    fs::rename(&tmp, path).map_err(|e| err(&e))
}
