//! `saltecs sweep`: runs variants of one scene (the product of `--vary`
//! lists, each a set of `--set` overrides), each into its own folder, then
//! measures what each variant cost and how far its physics is from a
//! reference variant.
//!
//! Data flow: parse the axes -> validate every variant's scene (nothing runs
//! if one is bad) -> run each variant as a child `saltecs scenario` process
//! (so that its wall time and peak memory are its own) -> per variant: the
//! report's fits, the time series' means over the statistics window, the
//! restitution one collision gives at the variant's step -> two-sample KS of
//! every distribution against the reference -> `sweep.parquet`,
//! `sweep.json`, `summary.md`.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Instant;

use arrow::array::{ArrayRef, BooleanArray, Float64Array, RecordBatch, StringArray};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use saltecs_components::scenario::*;
use saltecs_components::{DVec2, GrainState, StepStats};
use serde::{Deserialize, Serialize};

use crate::report::compare::{Window, compare};
use crate::report::run_report;
use crate::scenario::{LoadedScenario, from_scenario};
use crate::sim::Simulation;

/// One `--vary`: fields that vary together (zipped), with one list of values per field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Axis {
    pub fields: Vec<String>,
    /// `points[k][f]`: the value of field `f` at the axis's k-th point.
    pub points: Vec<Vec<String>>,
}

/// Splits `v1,v2,...` at commas outside brackets, so that `(1.0, 2.0)` stays one value.
fn split_values(s: &str) -> Vec<String> {
    let (mut out, mut cur, mut depth) = (Vec::new(), String::new(), 0i32);
    for ch in s.chars() {
        match ch {
            '(' | '[' | '{' => depth += 1,
            ')' | ']' | '}' => depth -= 1,
            _ => {}
        }
        if ch == ',' && depth == 0 {
            out.push(cur.trim().to_string());
            cur.clear();
        } else {
            cur.push(ch);
        }
    }
    out.push(cur.trim().to_string());
    out
}

/// Parses `field=v1,v2,...`, or zipped fields `a=1,2,3;b=4,5,6` (equal lengths).
pub fn parse_vary(spec: &str) -> Result<Axis, String> {
    let mut fields = Vec::new();
    let mut lists: Vec<Vec<String>> = Vec::new();
    for part in spec.split(';').map(str::trim).filter(|p| !p.is_empty()) {
        let (field, values) = part
            .split_once('=')
            .ok_or_else(|| format!("--vary `{spec}`: `{part}` has no `=`; write field=v1,v2,..."))?;
        let values = split_values(values);
        if values.iter().any(|v| v.is_empty()) {
            return Err(format!("--vary `{spec}`: `{field}` has an empty value"));
        }
        fields.push(field.trim().to_string());
        lists.push(values);
    }
    if fields.is_empty() {
        return Err(format!("--vary `{spec}`: no field given"));
    }
    let n = lists[0].len();
    if let Some((f, l)) = fields.iter().zip(&lists).find(|(_, l)| l.len() != n) {
        return Err(format!(
            "--vary `{spec}`: zipped fields need equal lists: `{}` has {n} values, `{f}` has {}",
            fields[0],
            l.len()
        ));
    }
    let points = (0..n).map(|k| lists.iter().map(|l| l[k].clone()).collect()).collect();
    Ok(Axis { fields, points })
}

/// One variant: its overrides, label and folder.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    pub index: usize,
    /// `field=value` pairs, comma separated (the short field names).
    pub label: String,
    /// The `--set` overrides that make it.
    pub sets: Vec<String>,
    /// Folder name under the sweep folder.
    pub folder: String,
    /// The variant this run is a copy of (`--seeds`; `None`: the run is the variant).
    #[serde(default)]
    pub group: Option<usize>,
    /// The copy's perturbation seed (`saltecs scenario --perturb`).
    #[serde(default)]
    pub copy: Option<u64>,
}

impl Variant {
    /// The label of the variant this run is (a copy's label without its `, copy k`).
    pub fn base_label(&self) -> &str {
        match self.copy {
            Some(_) => self.label.rsplit_once(", copy ").map_or(&self.label, |(b, _)| b),
            None => &self.label,
        }
    }

    /// Which variant of [`variants`] this run is (a copy's variant, or its own index).
    pub fn group_index(&self) -> usize {
        self.group.unwrap_or(self.index)
    }
}

/// Every variant `copies` times, each copy its own run (`<folder>_c<k>`,
/// perturbation seeds 1..=copies); one copy leaves the list as it is.
pub fn with_copies(list: Vec<Variant>, copies: usize) -> Vec<Variant> {
    if copies <= 1 {
        return list;
    }
    let mut out = Vec::new();
    for v in list {
        for c in 1..=copies as u64 {
            out.push(Variant {
                index: out.len(),
                label: format!("{}, copy {c}", v.label),
                sets: v.sets.clone(),
                folder: format!("{}_c{c}", v.folder),
                group: Some(v.index),
                copy: Some(c),
            });
        }
    }
    out
}

/// A field's name in labels: its last path segment (`gas.nx` -> `nx`).
pub fn short_name(field: &str) -> &str {
    field.rsplit('.').next().unwrap_or(field)
}

/// Which point of each axis variant `index` of [`variants`] takes (the
/// product, first axis slowest).
pub fn axis_points(axes: &[Axis], index: usize) -> Vec<usize> {
    let mut rest = index;
    let mut at: Vec<usize> = axes
        .iter()
        .rev()
        .map(|a| {
            let n = a.points.len().max(1);
            let k = rest % n;
            rest /= n;
            k
        })
        .collect();
    at.reverse();
    at
}

/// The product of the axes, the first axis varying slowest.
pub fn variants(axes: &[Axis]) -> Vec<Variant> {
    let mut combos: Vec<Vec<(String, String)>> = vec![Vec::new()];
    for axis in axes {
        let mut next = Vec::new();
        for c in &combos {
            for point in &axis.points {
                let mut c = c.clone();
                c.extend(axis.fields.iter().cloned().zip(point.iter().cloned()));
                next.push(c);
            }
        }
        combos = next;
    }
    combos
        .into_iter()
        .enumerate()
        .map(|(index, c)| {
            let label = c.iter().map(|(f, v)| format!("{}={v}", short_name(f))).collect::<Vec<_>>().join(", ");
            let slug: String = c
                .iter()
                .map(|(f, v)| format!("{}={v}", short_name(f)))
                .collect::<Vec<_>>()
                .join("_")
                .chars()
                .map(|ch| if ch.is_ascii_alphanumeric() || "=.-_".contains(ch) { ch } else { '_' })
                .collect();
            let folder = format!("v{index:02}_{slug}");
            Variant {
                index,
                label,
                sets: c.iter().map(|(f, v)| format!("{f}={v}")).collect(),
                folder,
                group: None,
                copy: None,
            }
        })
        .collect()
}

/// What to sweep and how.
#[derive(Clone, Debug)]
pub struct SweepOptions {
    pub scene: PathBuf,
    /// Overrides applied to every variant before its own.
    pub sets: Vec<String>,
    pub axes: Vec<Axis>,
    /// The reference: a variant's index or label (None: the variant that cost
    /// the most CPU time (`cost_s`: wall time where CPU time is not known), taken as the most resolved).
    pub reference: Option<String>,
    pub out: PathBuf,
    pub force: bool,
    /// Worker threads per variant.
    pub threads: usize,
    /// Variants run at once (None: cores / threads).
    pub jobs: Option<usize>,
    /// The saltecs binary that runs each variant.
    pub exe: PathBuf,
    /// Run nothing: measure the variant folders an earlier sweep left in `out`.
    pub analyse_only: bool,
    /// Every variant branches from this checkpoint (`saltecs scenario --from`).
    pub from: Option<PathBuf>,
    /// Perturbed copies of each variant (`--seeds`; 1: the variant alone).
    pub copies: usize,
    /// Measure every run from this time on [s] instead of its run.json
    /// `statistics_start_s` (with `analyse_only`: the same runs over another window).
    pub statistics_from_s: Option<f64>,
}

/// Everything measured of one variant.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct VariantResult {
    pub variant: Variant,
    /// None when it ran to its end; else why not.
    pub error: Option<String>,
    pub is_reference: bool,
    #[serde(deserialize_with = "nan_if_null")]
    pub wall_s: f64,
    /// CPU time of the variant's process [s]: the cost the charts use (it
    /// does not grow when variants share the machine); NaN when unknown.
    #[serde(deserialize_with = "nan_if_null")]
    pub cpu_s: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub particle_steps_per_s: f64,
    pub peak_memory_bytes: Option<u64>,
    pub steady_state_s: Option<f64>,
    #[serde(deserialize_with = "nan_if_null")]
    pub statistics_start_s: f64,
    /// Means over the statistics window.
    #[serde(deserialize_with = "nan_if_null")]
    pub flux_kg_m_s: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub bed_surface_m: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub airborne: f64,
    /// Eq. (25) decay length of q_v(z) [m].
    pub q_v_decay_length_m: Option<f64>,
    /// Fitted parameters of the paper's distributions, e.g. `impact_speed.B_m_s`.
    pub fits: BTreeMap<String, f64>,
    /// Normal restitution one collision gives at this variant's step and
    /// stiffness (mean over 10 phases of the first gap, 1 m/s), measured.
    #[serde(deserialize_with = "nan_if_null")]
    pub restitution_wall: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub restitution_pair: f64,
    /// The corrected Eq. (18) values.
    #[serde(deserialize_with = "nan_if_null")]
    pub restitution_wall_formula: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub restitution_pair_formula: f64,
    /// Two-sample KS distance to the reference per distribution, e.g. `impact_speed (events/crossing)`.
    pub ks_d: BTreeMap<String, f64>,
    /// The largest of `ks_d` over distributions with at least [`MIN_SAMPLES`] samples on both sides.
    #[serde(deserialize_with = "nan_if_null")]
    pub ks_max: f64,
    /// Relative errors against the reference (NaN for the reference's own undefined ones).
    #[serde(deserialize_with = "nan_if_null")]
    pub flux_rel_error: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub bed_surface_error_m: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub q_v_decay_rel_error: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub restitution_wall_error: f64,
}

impl VariantResult {
    /// The cost the sweep compares: CPU time where known, else wall time [s].
    pub fn cost_s(&self) -> f64 {
        if self.cpu_s.is_finite() { self.cpu_s } else { self.wall_s }
    }
}

/// JSON has no NaN (serde_json writes null): read null back as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Distributions with fewer samples than this are left out of `ks_max`: a
/// probe sees the same grain in many consecutive samples, so the effective
/// sample is smaller than the count, and a few hundred rows (the top probe of
/// a small box) give KS distances of 0.2-0.3 between runs that differ only in
/// their seed.
pub const MIN_SAMPLES: usize = 300;

/// A finished sweep.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SweepSummary {
    pub scene: String,
    pub sets: Vec<String>,
    pub axes: Vec<Axis>,
    pub threads_per_variant: usize,
    pub jobs: usize,
    pub reference: Option<usize>,
    pub reference_rule: String,
    pub results: Vec<VariantResult>,
    /// The statistics start every run was measured from, when one was given for all.
    #[serde(default)]
    pub statistics_from_s: Option<f64>,
    /// The checkpoint every variant branched from.
    #[serde(default)]
    pub from: Option<String>,
    /// Perturbed copies per variant (0 or 1: none).
    #[serde(default)]
    pub copies: usize,
    /// Each variant over its copies (empty without copies).
    #[serde(default)]
    pub groups: Vec<GroupResult>,
}

/// Mean, standard deviation and count of a measure over a variant's copies
/// (NaN copies left out; sd NaN below two).
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Spread {
    #[serde(deserialize_with = "nan_if_null")]
    pub mean: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub sd: f64,
    pub n: usize,
}

impl Spread {
    pub fn of(xs: impl IntoIterator<Item = f64>) -> Spread {
        let v: Vec<f64> = xs.into_iter().filter(|x| x.is_finite()).collect();
        let n = v.len();
        if n == 0 {
            return Spread { mean: f64::NAN, sd: f64::NAN, n };
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let sd =
            if n > 1 { (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt() } else { f64::NAN };
        Spread { mean, sd, n }
    }

    /// Standard error of the mean.
    pub fn se(&self) -> f64 {
        self.sd / (self.n as f64).sqrt()
    }
}

/// One variant over its perturbed copies, against the reference variant's copies.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct GroupResult {
    /// The variant's index in the product of the axes.
    pub group: usize,
    pub label: String,
    pub is_reference: bool,
    /// Copies that ran to their end.
    pub copies_ok: usize,
    pub cpu_s: Spread,
    pub flux_kg_m_s: Spread,
    /// `(mean flux - reference mean flux) / reference mean flux`, and twice its standard error.
    #[serde(deserialize_with = "nan_if_null")]
    pub flux_rel_change: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub flux_rel_change_2se: f64,
    /// The flux differs from the reference's by more than twice the combined standard error.
    pub flux_significant: bool,
    /// KS max against the reference's first copy, over the copies. For the
    /// reference's own copies 2..N this is the noise floor.
    pub ks_max: Spread,
    /// Mean KS max above the noise floor's by more than twice the combined standard error.
    pub ks_significant: bool,
    pub bed_surface_m: Spread,
    pub q_v_decay_length_m: Spread,
}

/// Runs a sweep into `opts.out`.
pub fn run_sweep(opts: &SweepOptions) -> Result<SweepSummary, String> {
    if opts.axes.is_empty() {
        return Err("sweep: give at least one --vary field=v1,v2,...".into());
    }
    if opts.copies > 1 && opts.from.is_none() {
        return Err("sweep: --seeds N makes perturbed copies of a checkpoint's state: give --from CHECKPOINT".into());
    }
    let list = with_copies(variants(&opts.axes), opts.copies);
    let ck = opts.from.as_deref().map(crate::checkpoint::read).transpose()?;
    // Every variant is validated before anything runs (and its branch, with --from).
    let mut scenes = Vec::new();
    for v in &list {
        let sets: Vec<String> = opts.sets.iter().chain(&v.sets).cloned().collect();
        let scene = crate::scenario::load(&opts.scene, &sets).map_err(|e| format!("variant `{}`: {e}", v.label))?;
        if let Some((dir, ck)) = &ck {
            crate::run::branch_changes(&scene, dir, ck).map_err(|e| format!("variant `{}`: {e}", v.label))?;
        }
        scenes.push(scene);
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut jobs = opts.jobs.unwrap_or((cores / opts.threads.max(1)).max(1)).max(1);
    let mut threads = opts.threads;
    if opts.analyse_only {
        // How the variants were run is the earlier sweep's, not this command's.
        if let Ok(prev) = read_summary(&opts.out) {
            (jobs, threads) = (prev.jobs, prev.threads_per_variant);
        }
    }
    let outcomes = if opts.analyse_only {
        if !opts.out.is_dir() {
            return Err(format!("--analyse-only: no sweep folder `{}`", opts.out.display()));
        }
        list.iter()
            .map(|v| {
                let run = opts.out.join(&v.folder).join("run.json");
                if run.exists() { Ok(f64::NAN) } else { Err(format!("no {}", run.display())) }
            })
            .collect()
    } else {
        if opts.out.exists() {
            if !opts.force {
                return Err(format!("sweep folder `{}` exists; use --force to replace it", opts.out.display()));
            }
            fs::remove_dir_all(&opts.out).map_err(|e| format!("cannot remove `{}`: {e}", opts.out.display()))?;
        }
        fs::create_dir_all(opts.out.join("logs"))
            .map_err(|e| format!("cannot create `{}`: {e}", opts.out.display()))?;
        run_children(opts, &list, jobs)?
    };

    let mut results: Vec<VariantResult> = list
        .iter()
        .zip(&scenes)
        .zip(outcomes)
        .map(|((v, scene), outcome)| measure_variant(&opts.out, v, scene, outcome, opts.statistics_from_s))
        .collect();
    let reference = pick_reference(&results, opts.reference.as_deref(), opts.copies > 1)?;
    if let Some(r) = reference {
        let ref_dir = opts.out.join(&results[r].variant.folder);
        let (rf, rb, rq, re) = (
            results[r].flux_kg_m_s,
            results[r].bed_surface_m,
            results[r].q_v_decay_length_m,
            results[r].restitution_wall,
        );
        for (i, res) in results.iter_mut().enumerate() {
            res.is_reference = i == r;
            if res.error.is_some() {
                continue;
            }
            res.flux_rel_error = (res.flux_kg_m_s - rf) / rf;
            res.bed_surface_error_m = res.bed_surface_m - rb;
            res.q_v_decay_rel_error = match (res.q_v_decay_length_m, rq) {
                (Some(a), Some(b)) => (a - b) / b,
                _ => f64::NAN,
            };
            res.restitution_wall_error = res.restitution_wall - re;
            let dir = opts.out.join(&res.variant.folder);
            let window = Window { from: opts.statistics_from_s, until: None };
            match compare(&dir, window, &ref_dir, window) {
                Ok(rows) => {
                    let mut max = 0.0f64;
                    for c in rows {
                        if c.n == 0 || c.n_ref == 0 {
                            continue;
                        }
                        if c.n >= MIN_SAMPLES && c.n_ref >= MIN_SAMPLES {
                            max = max.max(c.ks_d);
                        }
                        if c.ks_d.is_finite() {
                            res.ks_d.insert(format!("{} ({})", c.quantity, c.source), c.ks_d);
                        }
                    }
                    res.ks_max = max;
                }
                Err(e) => res.error = Some(format!("comparing with the reference: {e}")),
            }
        }
    }
    let groups = if opts.copies > 1 { group_results(&results, reference) } else { Vec::new() };
    let summary = SweepSummary {
        from: ck.as_ref().map(|(dir, _)| dir.display().to_string()),
        statistics_from_s: opts.statistics_from_s,
        copies: opts.copies,
        groups,
        scene: opts.scene.display().to_string(),
        sets: opts.sets.clone(),
        axes: opts.axes.clone(),
        threads_per_variant: threads,
        jobs,
        reference,
        reference_rule: match &opts.reference {
            Some(r) => format!("named with --reference {r}"),
            None => "the variant with the largest CPU time (taken as the most resolved)".into(),
        },
        results,
    };
    let json = serde_json::to_string_pretty(&summary).map_err(|e| e.to_string())?;
    crate::output::write_atomic(&opts.out.join("sweep.json"), json.as_bytes())?;
    write_parquet(&opts.out.join("sweep.parquet"), &summary)?;
    crate::output::write_atomic(&opts.out.join("summary.md"), markdown(&summary).as_bytes())?;
    Ok(summary)
}

/// How a child run ended: its wall time, or why it failed.
type Outcome = Result<f64, String>;

/// Runs every variant as `saltecs scenario`, `jobs` at a time, logs under `logs/`.
fn run_children(opts: &SweepOptions, list: &[Variant], jobs: usize) -> Result<Vec<Outcome>, String> {
    let mut outcomes: Vec<Option<Outcome>> = vec![None; list.len()];
    let mut running: Vec<(usize, std::process::Child, Instant)> = Vec::new();
    let mut next = 0;
    while next < list.len() || !running.is_empty() {
        while running.len() < jobs && next < list.len() {
            let v = &list[next];
            let log = fs::File::create(opts.out.join("logs").join(format!("{}.log", v.folder)))
                .map_err(|e| format!("cannot create the log of `{}`: {e}", v.label))?;
            let mut cmd = Command::new(&opts.exe);
            cmd.arg("scenario").arg(&opts.scene);
            for s in opts.sets.iter().chain(&v.sets) {
                cmd.arg("--set").arg(s);
            }
            cmd.arg("--out").arg(opts.out.join(&v.folder)).arg("--threads").arg(opts.threads.to_string());
            if let Some(from) = &opts.from {
                cmd.arg("--from").arg(from);
            }
            if let Some(c) = v.copy {
                cmd.arg("--perturb").arg(c.to_string());
            }
            cmd.arg("--quiet").stdin(Stdio::null()).stdout(log.try_clone().map_err(|e| e.to_string())?).stderr(log);
            let child = cmd.spawn().map_err(|e| format!("cannot start `{}`: {e}", opts.exe.display()))?;
            eprintln!("sweep: started {} ({}/{})", v.label, next + 1, list.len());
            running.push((next, child, Instant::now()));
            next += 1;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
        let mut k = 0;
        while k < running.len() {
            if let Some(status) = running[k].1.try_wait().map_err(|e| e.to_string())? {
                let (i, _, t0) = running.swap_remove(k);
                let wall = t0.elapsed().as_secs_f64();
                outcomes[i] = Some(if status.success() {
                    Ok(wall)
                } else {
                    let log = fs::read_to_string(opts.out.join("logs").join(format!("{}.log", list[i].folder)))
                        .unwrap_or_default();
                    let last = log.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").to_string();
                    Err(format!("exited with {status}: {last}"))
                });
                eprintln!("sweep: finished {} in {wall:.1} s", list[i].label);
            } else {
                k += 1;
            }
        }
    }
    Ok(outcomes.into_iter().map(|o| o.expect("every variant ran")).collect())
}

/// Reads one finished variant: run.json, report fits, time-series means, restitution.
fn measure_variant(
    out: &Path,
    v: &Variant,
    scene: &LoadedScenario,
    outcome: Outcome,
    from_s: Option<f64>,
) -> VariantResult {
    let mut r = VariantResult { variant: v.clone(), ..VariantResult::default() };
    let (fw, fp) = (scene.derived.restitution_wall, scene.derived.restitution_pair);
    r.restitution_wall_formula = fw;
    r.restitution_pair_formula = fp;
    (r.restitution_wall, r.restitution_pair) = measured_restitution(&scene.scenario);
    let nan = f64::NAN;
    (r.flux_rel_error, r.bed_surface_error_m, r.q_v_decay_rel_error, r.restitution_wall_error, r.ks_max) =
        (nan, nan, nan, nan, nan);
    let wall = match outcome {
        Ok(w) => w,
        Err(e) => {
            r.error = Some(e);
            return r;
        }
    };
    let dir = out.join(&v.folder);
    let run: serde_json::Value = match fs::read_to_string(dir.join("run.json")).map(|s| serde_json::from_str(&s)) {
        Ok(Ok(j)) => j,
        _ => {
            r.error = Some("no readable run.json".into());
            return r;
        }
    };
    r.wall_s = run.get("wall_s").and_then(|x| x.as_f64()).unwrap_or(wall);
    r.cpu_s = run.get("cpu_s").and_then(|x| x.as_f64()).unwrap_or(nan);
    r.particle_steps_per_s = run.get("particle_steps_per_s").and_then(|x| x.as_f64()).unwrap_or(nan);
    r.peak_memory_bytes = run.get("peak_memory_bytes").and_then(|x| x.as_u64());
    r.steady_state_s = run.get("steady_state_s").and_then(|x| x.as_f64());
    r.statistics_start_s = from_s.or_else(|| run.get("statistics_start_s").and_then(|x| x.as_f64())).unwrap_or(0.0);
    match run_report(&dir, from_s) {
        Ok(rep) => {
            let m = |c: &str| rep.series_means.get(c).copied().unwrap_or(nan);
            (r.flux_kg_m_s, r.bed_surface_m, r.airborne) = (m("flux_kg_m_s"), m("bed_surface_m"), m("airborne"));
            for f in &rep.fits {
                let wanted = f.source == "events/crossing" || f.source.starts_with("probes/") || f.source == "profiles";
                if !wanted {
                    continue;
                }
                let tail = f.source.rsplit('/').next().unwrap_or("");
                let key =
                    if f.source.starts_with("probes/") { format!("{}.{tail}", f.quantity) } else { f.quantity.clone() };
                if f.p1.is_finite() {
                    r.fits.insert(format!("{key}.{}", f.p1_name), f.p1);
                }
                if let (Some(n), Some(p)) = (&f.p2_name, f.p2.filter(|p| p.is_finite())) {
                    r.fits.insert(format!("{key}.{n}"), p);
                }
                if f.quantity == "q_v_decay" {
                    r.q_v_decay_length_m = f.p2;
                }
            }
        }
        Err(e) => r.error = Some(format!("report: {e}")),
    }
    r
}

/// The reference run: the one named (index, label or folder; with copies,
/// a variant's index or label names its first copy), or the costliest.
/// With copies, the costliest variant on average, its first copy.
fn pick_reference(results: &[VariantResult], named: Option<&str>, copies: bool) -> Result<Option<usize>, String> {
    if copies && named.is_none() {
        let mut by_group: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
        for r in results.iter().filter(|r| r.error.is_none()) {
            by_group.entry(r.variant.group_index()).or_default().push(r.cost_s());
        }
        let costliest = by_group
            .iter()
            .map(|(g, c)| (*g, c.iter().sum::<f64>() / c.len() as f64))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(g, _)| g);
        return Ok(
            costliest.and_then(|g| results.iter().position(|r| r.variant.group_index() == g && r.error.is_none()))
        );
    }
    if let Some(name) = named {
        let i = results
            .iter()
            .position(|r| {
                // With copies a number names a variant (its first copy that ran), not a run.
                let index = if copies { r.variant.group_index() } else { r.variant.index };
                let own = index.to_string() == name || r.variant.label == name || r.variant.folder == name;
                own || (copies && r.variant.base_label() == name && r.error.is_none())
            })
            .ok_or_else(|| {
                let labels: Vec<String> =
                    results.iter().map(|r| format!("{}: {}", r.variant.index, r.variant.label)).collect();
                format!("--reference `{name}` is not a variant; the variants are {}", labels.join("; "))
            })?;
        if let Some(e) = &results[i].error {
            return Err(format!("the reference `{}` failed: {e}", results[i].variant.label));
        }
        return Ok(Some(i));
    }
    Ok(results
        .iter()
        .enumerate()
        .filter(|(_, r)| r.error.is_none())
        .max_by(|a, b| a.1.cost_s().total_cmp(&b.1.cost_s()))
        .map(|(i, _)| i))
}

/// Each variant over its copies. The errors of every run are against the
/// reference's first copy; the reference's other copies measure the noise
/// floor: the KS distance two copies of one variant have from each other.
pub fn group_results(results: &[VariantResult], reference: Option<usize>) -> Vec<GroupResult> {
    let mut groups: BTreeMap<usize, Vec<&VariantResult>> = BTreeMap::new();
    for r in results {
        groups.entry(r.variant.group_index()).or_default().push(r);
    }
    let ref_group = reference.map(|i| results[i].variant.group_index());
    let ok = |rs: &[&VariantResult]| -> Vec<VariantResult> {
        rs.iter().filter(|r| r.error.is_none()).map(|r| (*r).clone()).collect()
    };
    let ref_runs: Vec<VariantResult> = ref_group.map(|g| ok(&groups[&g])).unwrap_or_default();
    let ref_flux = Spread::of(ref_runs.iter().map(|r| r.flux_kg_m_s));
    // The noise floor: the reference's copies other than the one all are compared with.
    let noise = Spread::of(
        ref_runs
            .iter()
            .filter(|r| Some(r.variant.index) != reference.map(|i| results[i].variant.index))
            .map(|r| r.ks_max),
    );
    groups
        .iter()
        .map(|(&g, rs)| {
            let runs = ok(rs);
            let flux = Spread::of(runs.iter().map(|r| r.flux_kg_m_s));
            let is_reference = Some(g) == ref_group;
            let ks = if is_reference { noise } else { Spread::of(runs.iter().map(|r| r.ks_max)) };
            let two_se = |a: &Spread, b: &Spread| 2.0 * (a.se().powi(2) + b.se().powi(2)).sqrt();
            let flux_rel_change = (flux.mean - ref_flux.mean) / ref_flux.mean;
            let flux_rel_change_2se = two_se(&flux, &ref_flux) / ref_flux.mean;
            let label = rs[0].variant.base_label().to_string();
            GroupResult {
                group: g,
                label,
                is_reference,
                copies_ok: runs.len(),
                cpu_s: Spread::of(runs.iter().map(|r| r.cost_s())),
                flux_kg_m_s: flux,
                flux_rel_change,
                flux_rel_change_2se,
                flux_significant: !is_reference && flux_rel_change.abs() > flux_rel_change_2se,
                ks_significant: !is_reference && ks.mean - noise.mean > two_se(&ks, &noise),
                ks_max: ks,
                bed_surface_m: Spread::of(runs.iter().map(|r| r.bed_surface_m)),
                q_v_decay_length_m: Spread::of(runs.iter().map(|r| r.q_v_decay_length_m.unwrap_or(f64::NAN))),
            }
        })
        .collect()
}

/// Restitution of one grain against the wall and of a head-on pair, at the
/// scene's grains, contact law and particle step, closing at 1 m/s, no
/// gravity or gas: the mean over 10 phases of where in a step the contact
/// begins (a contact lasts only a few steps at coarse steps, so one phase
/// alone is not the step's restitution).
pub fn measured_restitution(s: &Scenario) -> (f64, f64) {
    let d = s.grains.diameter_m;
    let dt = s.time.particle_step_s;
    let box_m = (60.0 * d).max(0.01);
    let mut t = s.clone();
    t.name = "restitution".into();
    t.domain = Domain { width_m: box_m, height_m: box_m };
    t.grains.bed_count = 1;
    t.grains.launched_count = 0;
    t.grains.bed_csv = None;
    t.grains.launch_height_m = 0.5 * box_m;
    t.physics = Physics { gravity_m_s2: 0.0, gas: GasModel::None, magnus: false, fluid_torque: false };
    t.bottom_wall = BottomWall::Smooth;
    t.top = TopBoundary::Reflective;
    t.time.substeps_per_gas_step = 1;
    t.time.allow_above_tsuji_limit = true;
    t.output = Output { probe_heights_m: vec![0.4 * box_m], ..Output::new("unused", 1.0) };
    let Ok(scene) = from_scenario(t, PathBuf::new(), &[]) else { return (f64::NAN, f64::NAN) };
    let grain = |id: u32, x: f64, y: f64, u: f64, v: f64| GrainState {
        id,
        pos: DVec2::new(x, y),
        vel: DVec2::new(u, v),
        omega: 0.0,
        diameter_m: d,
        fixed: false,
    };
    let v = 1.0;
    let collide = |grains: &[GrainState]| -> Option<Vec<GrainState>> {
        let mut sim = Simulation::new(&scene, grains, 1).ok()?;
        let mut touched = false;
        // Far more steps than a contact lasts at any allowed step.
        for _ in 0..200_000 {
            sim.step();
            let st = *sim.world.resource::<StepStats>();
            if st.pair_contacts + st.wall_contacts > 0 {
                touched = true;
            } else if touched {
                return Some(sim.snapshot());
            }
        }
        None
    };
    let (mut ew, mut ep, mut n) = (0.0, 0.0, 0);
    for k in 0..10 {
        let gap = v * dt * (2.0 + k as f64 / 10.0);
        let Some(w) = collide(&[grain(0, 0.5 * box_m, 0.5 * d + gap, 0.0, -v)]) else { return (f64::NAN, f64::NAN) };
        let (x1, x2) = (0.5 * box_m - 0.5 * d - 0.5 * gap, 0.5 * box_m + 0.5 * d + 0.5 * gap);
        let Some(p) = collide(&[grain(0, x1, 0.5 * box_m, 0.5 * v, 0.0), grain(1, x2, 0.5 * box_m, -0.5 * v, 0.0)])
        else {
            return (f64::NAN, f64::NAN);
        };
        ew += w[0].vel.y / v;
        ep += (p[1].vel.x - p[0].vel.x) / v;
        n += 1;
    }
    (ew / n as f64, ep / n as f64)
}

/// The sweep table: one row per variant, columns with units.
fn write_parquet(path: &Path, s: &SweepSummary) -> Result<(), String> {
    let err = |e: &dyn std::fmt::Display| format!("writing `{}`: {e}", path.display());
    let rs = &s.results;
    let mut fields = vec![
        Field::new("variant", DataType::Utf8, false),
        Field::new("folder", DataType::Utf8, false),
        Field::new("overrides", DataType::Utf8, false),
        Field::new("error", DataType::Utf8, true),
        Field::new("is_reference", DataType::Boolean, false),
    ];
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rs.iter().map(|r| r.variant.label.clone()))),
        Arc::new(StringArray::from_iter_values(rs.iter().map(|r| r.variant.folder.clone()))),
        Arc::new(StringArray::from_iter_values(rs.iter().map(|r| r.variant.sets.join(" ")))),
        Arc::new(StringArray::from_iter(rs.iter().map(|r| r.error.clone()))),
        Arc::new(BooleanArray::from_iter(rs.iter().map(|r| Some(r.is_reference)))),
    ];
    let mut num = |name: &str, f: &dyn Fn(&VariantResult) -> Option<f64>| {
        fields.push(Field::new(name, DataType::Float64, true));
        cols.push(Arc::new(Float64Array::from_iter(rs.iter().map(f))));
    };
    let fin = |x: f64| if x.is_finite() { Some(x) } else { None };
    num("wall_s", &|r| fin(r.wall_s).filter(|_| r.error.is_none()));
    num("cpu_s", &|r| fin(r.cpu_s));
    num("particle_steps_per_s", &|r| fin(r.particle_steps_per_s));
    num("peak_memory_mib", &|r| r.peak_memory_bytes.map(|b| b as f64 / 1048576.0));
    num("steady_state_s", &|r| r.steady_state_s);
    num("statistics_start_s", &|r| Some(r.statistics_start_s));
    num("flux_kg_m_s", &|r| fin(r.flux_kg_m_s));
    num("flux_rel_error", &|r| fin(r.flux_rel_error));
    num("bed_surface_m", &|r| fin(r.bed_surface_m));
    num("bed_surface_error_m", &|r| fin(r.bed_surface_error_m));
    num("airborne", &|r| fin(r.airborne));
    num("q_v_decay_length_m", &|r| r.q_v_decay_length_m);
    num("q_v_decay_rel_error", &|r| fin(r.q_v_decay_rel_error));
    num("restitution_wall_measured", &|r| fin(r.restitution_wall));
    num("restitution_pair_measured", &|r| fin(r.restitution_pair));
    num("restitution_wall_eq18", &|r| fin(r.restitution_wall_formula));
    num("restitution_pair_eq18", &|r| fin(r.restitution_pair_formula));
    num("restitution_wall_error", &|r| fin(r.restitution_wall_error));
    num("ks_max", &|r| fin(r.ks_max));
    // Fitted parameters and KS distances: the union of names over variants.
    let fit_names: std::collections::BTreeSet<String> = rs.iter().flat_map(|r| r.fits.keys().cloned()).collect();
    for name in fit_names {
        num(&format!("fit.{name}"), &|r| r.fits.get(&name).copied());
    }
    let ks_names: std::collections::BTreeSet<String> = rs.iter().flat_map(|r| r.ks_d.keys().cloned()).collect();
    for name in ks_names {
        num(&format!("ks_d.{name}"), &|r| r.ks_d.get(&name).copied());
    }
    let schema = Arc::new(Schema::new(fields));
    let batch = RecordBatch::try_new(schema.clone(), cols).map_err(|e| err(&e))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).expect("zstd level 3 exists")))
        .build();
    let tmp = path.with_file_name(".sweep.parquet.tmp");
    let file = fs::File::create(&tmp).map_err(|e| err(&e))?;
    let mut w = ArrowWriter::try_new(file, schema, Some(props)).map_err(|e| err(&e))?;
    w.write(&batch).map_err(|e| err(&e))?;
    w.close().map_err(|e| err(&e))?;
    fs::rename(&tmp, path).map_err(|e| err(&e))
}

fn opt(x: Option<f64>, prec: usize) -> String {
    x.filter(|v| v.is_finite()).map_or("-".into(), |v| format!("{v:.prec$}"))
}

/// The printed summary: one row per variant.
pub fn markdown(s: &SweepSummary) -> String {
    let mut out = format!(
        "# Sweep of `{}`\n\nReference: {} ({}). {} thread(s) per variant, {} variant(s) at once.\n\n",
        s.scene,
        s.reference.map_or("none (every variant failed)".into(), |r| format!("`{}`", s.results[r].variant.label)),
        s.reference_rule,
        s.threads_per_variant,
        s.jobs
    );
    if let Some(t) = s.statistics_from_s {
        out.push_str(&format!("Every run measured from t = {t} s on.\n\n"));
    }
    out.push_str(
        "| variant | CPU s | wall s | particle-steps/s | peak MiB | steady s | flux kg/(m s) | flux err | bed surface mm | \
         q_v decay mm | e wall (Eq. 18) | KS max |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in &s.results {
        let name = if r.is_reference { format!("**{}** (ref)", r.variant.label) } else { r.variant.label.clone() };
        if let Some(e) = &r.error {
            out.push_str(&format!("| {name} | failed: {e} ||||||||||\n"));
            continue;
        }
        out.push_str(&format!(
            "| {name} | {} | {:.1} | {:.3e} | {} | {} | {:.3} | {} | {:.2} | {} | {:.3} ({:.3}) | {} |\n",
            opt(Some(r.cpu_s), 1),
            r.wall_s,
            r.particle_steps_per_s,
            opt(r.peak_memory_bytes.map(|b| b as f64 / 1048576.0), 0),
            opt(r.steady_state_s, 3),
            r.flux_kg_m_s,
            opt(Some(r.flux_rel_error * 100.0), 1) + "%",
            r.bed_surface_m * 1e3,
            opt(r.q_v_decay_length_m.map(|x| x * 1e3), 2),
            r.restitution_wall,
            r.restitution_wall_formula,
            opt(Some(r.ks_max), 3),
        ));
    }
    out.push_str(&format!(
        "\nKS max: the largest two-sample KS distance to the reference over the impact/lift-off speed and angle \
         distributions and the u, v, v* distributions at each probe height, among those with at least {MIN_SAMPLES} \
         samples on both sides. Flux, bed surface and airborne count are means over each variant's statistics window.\n"
    ));
    if !s.groups.is_empty() {
        out.push_str(&group_markdown(s));
    }
    out
}

/// The variants over their copies: each measure as mean +- sd, and whether its change is significant.
pub fn group_markdown(s: &SweepSummary) -> String {
    let mut out = format!(
        "\n## Over {} perturbed copies per variant (from {})\n\n| variant | copies | CPU s | flux kg/(m s) | \
         flux change | significant | KS max | above noise | bed surface mm |\n|---|---|---|---|---|---|---|---|---|\n",
        s.copies,
        s.from.as_deref().unwrap_or("-")
    );
    let pm = |x: &Spread, scale: f64, digits: usize| {
        if x.n == 0 {
            "-".to_string()
        } else if x.sd.is_finite() {
            format!("{:.digits$} +- {:.digits$}", x.mean * scale, x.sd * scale)
        } else {
            format!("{:.digits$}", x.mean * scale)
        }
    };
    for g in &s.groups {
        let name = if g.is_reference { format!("**{}** (ref)", g.label) } else { g.label.clone() };
        let yes = |b: bool| {
            if g.is_reference {
                "-"
            } else if b {
                "yes"
            } else {
                "no"
            }
        };
        out.push_str(&format!(
            "| {name} | {} | {} | {} | {:+.1}% +- {:.1}% | {} | {} | {} | {} |\n",
            g.copies_ok,
            pm(&g.cpu_s, 1.0, 0),
            pm(&g.flux_kg_m_s, 1.0, 4),
            100.0 * g.flux_rel_change,
            100.0 * g.flux_rel_change_2se,
            yes(g.flux_significant),
            pm(&g.ks_max, 1.0, 3),
            yes(g.ks_significant),
            pm(&g.bed_surface_m, 1e3, 2),
        ));
    }
    out.push_str(
        "\nEvery copy branches from the same checkpoint, its grain velocities scaled by 1 + 1e-6 r (r uniform in \
         [-1, 1) from the copy's seed). Flux change: the variant's mean over its copies against the reference's, \
         +- twice the combined standard error; significant when it is larger. KS max of every run is against the \
         reference's first copy; the reference's row is its other copies': the noise floor. Above noise: the \
         variant's mean KS max exceeds the floor's by more than twice the combined standard error.\n",
    );
    out
}

/// Reads a sweep folder's `sweep.json`.
pub fn read_summary(dir: &Path) -> Result<SweepSummary, String> {
    let text = fs::read_to_string(dir.join("sweep.json"))
        .map_err(|e| format!("`{}` has no readable sweep.json: {e}", dir.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}/sweep.json: {e}", dir.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vary_lists_keep_bracketed_values_and_zip_fields() {
        let a = parse_vary("grains.launch_velocity_m_s=(1.0, 2.0),(3.0, 4.0)").unwrap();
        assert_eq!(a.points, vec![vec!["(1.0, 2.0)".to_string()], vec!["(3.0, 4.0)".to_string()]]);
        let z = parse_vary("contact.stiffness_n_m=375,1500;time.particle_step_s=4e-6,2e-6").unwrap();
        assert_eq!(z.fields, vec!["contact.stiffness_n_m", "time.particle_step_s"]);
        assert_eq!(z.points[1], vec!["1500".to_string(), "2e-6".to_string()]);
        let e = parse_vary("a=1,2;b=3").unwrap_err();
        assert!(e.contains("equal lists") && e.contains("`b` has 1"), "{e}");
        assert!(parse_vary("a").unwrap_err().contains("no `=`"));
    }

    #[test]
    fn variants_are_the_product_first_axis_slowest() {
        let axes = [parse_vary("x.a=1,2").unwrap(), parse_vary("y.b=p,q,r").unwrap()];
        let v = variants(&axes);
        assert_eq!(v.len(), 6);
        assert_eq!(v[0].sets, vec!["x.a=1", "y.b=p"]);
        assert_eq!(v[4].sets, vec!["x.a=2", "y.b=q"]);
        assert_eq!(v[4].label, "a=2, b=q");
        assert_eq!(v[4].folder, "v04_a=2_b=q");
        // Each variant's index gives back the axis points its sets came from.
        for var in &v {
            let at = axis_points(&axes, var.index);
            let sets: Vec<String> = axes
                .iter()
                .zip(&at)
                .flat_map(|(a, &k)| a.fields.iter().zip(&a.points[k]).map(|(f, x)| format!("{f}={x}")))
                .collect();
            assert_eq!(sets, var.sets, "variant {}", var.index);
        }
    }
}
