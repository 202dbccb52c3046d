//! Running a scene to its end: output folder, time series, progress, summary.

use std::path::PathBuf;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use saltecs_components::*;

use crate::output::{RunMetadata, create_run_dir};
use crate::probe::TableStats;
use crate::probes::{HeightProbes, ImpactBand, Profiles, TimeSeries};
use crate::scenario::LoadedScenario;
use crate::sim::Simulation;

/// How to run a scene.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Output folder (default: the scenario's `output.folder`).
    pub out: Option<PathBuf>,
    /// Replace an existing output folder.
    pub force: bool,
    /// Worker threads for the force loops.
    pub threads: usize,
    /// Show a progress bar (hidden anyway when stderr is not a terminal).
    pub progress: bool,
}

/// What a finished run reports.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunSummary {
    pub name: String,
    pub saltecs_version: String,
    pub seed: u64,
    pub grains: usize,
    pub threads: usize,
    pub particle_steps: u64,
    pub simulated_s: f64,
    pub wall_s: f64,
    pub particle_steps_per_s: f64,
    pub pair_list_builds: u64,
    /// Grain diameter [m].
    pub grain_diameter_m: f64,
    /// Heights of the velocity probes above the bed [m].
    pub probe_heights_m: Vec<f64>,
    /// Height of the impact/lift-off band above the bed [m].
    pub impact_band_m: f64,
    /// Bed surface at the end of the run [m].
    pub bed_surface_final_m: f64,
    /// The steady-state criterion, in words.
    pub steady_state_criterion: String,
    /// When the steady state was detected [s] (`None`: not reached in this run).
    pub steady_state_s: Option<f64>,
    /// Where statistics start [s]: the scene's `output.steady_state.statistics_start_s`
    /// if set, else the detected steady state (`None` when neither).
    pub statistics_start_s: Option<f64>,
    /// `scene` or `steady_state` or `none`.
    pub statistics_start_source: String,
    /// `sustained` (grains airborne at the last sample), `died` (grains flew,
    /// then none was airborne from `transport_died_s` to the end) or `none`
    /// (no grain was ever airborne): airborne is a centre more than one
    /// diameter above the bed surface.
    pub transport: String,
    /// When transport died [s] (see `transport`).
    pub transport_died_s: Option<f64>,
    /// Airborne grains at the last sample.
    pub airborne_final: u64,
    /// Rows and parts of each table.
    pub tables: std::collections::BTreeMap<String, TableStats>,
    /// Rows the engine counted per `events` method/kind and per probe (to check the tables against).
    pub counts: std::collections::BTreeMap<String, u64>,
    /// Mean horizontal velocity of each probe's rows, as the engine summed it [m/s].
    pub probe_mean_u_m_s: std::collections::BTreeMap<String, f64>,
    /// Wall time per phase [s].
    pub phase_seconds: std::collections::BTreeMap<String, f64>,
    /// Why the run stopped before its end (a non-finite state), if it did:
    /// then the tables hold everything sampled before it.
    pub error: Option<String>,
    /// Peak resident memory of the process [bytes] (Linux VmHWM; None elsewhere).
    pub peak_memory_bytes: Option<u64>,
    /// CPU time of the whole process, user plus system [s] (Linux; None elsewhere).
    pub cpu_s: Option<f64>,
    pub output_folder: String,
}

/// Runs a scene from its initial state to `time.duration_s`.
pub fn run_scene(scene: &LoadedScenario, opts: &RunOptions) -> Result<RunSummary, String> {
    run_scene_with(scene, opts, |_, _, _| Ok(()))
}

/// Runs a scene like [`run_scene`], after `add_probes` has added the caller's
/// own probes (`sim.add_probe(...)`, see `examples/custom_probe.rs`) next to the built-in ones.
pub fn run_scene_with(
    scene: &LoadedScenario,
    opts: &RunOptions,
    add_probes: impl FnOnce(&mut Simulation, &std::path::Path, &RunMetadata) -> Result<(), String>,
) -> Result<RunSummary, String> {
    let s = &scene.scenario;
    let out = opts.out.clone().unwrap_or_else(|| PathBuf::from(&s.output.folder));
    let grains = crate::init::initial_state(s, &scene.base_dir)?;
    create_run_dir(&out, opts.force)?;
    crate::output::write_atomic(&out.join("scenario.ron"), scene.text.as_bytes())?;
    let meta = RunMetadata { scenario_ron: scene.text.clone(), seed: s.grains.seed };

    let mut sim = Simulation::new(scene, &grains, opts.threads)?;
    let o = &s.output;
    sim.add_probe(TimeSeries::new(s), &out, &meta)?;
    sim.add_probe(ImpactBand::new(o.impact_band_m), &out, &meta)?;
    sim.add_probe(HeightProbes::new(&o.probe_heights_m, o.probe_band_m), &out, &meta)?;
    sim.enable_stress_profile(s);
    sim.add_probe(Profiles::new(s), &out, &meta)?;
    add_probes(&mut sim, &out, &meta)?;
    let Advanced { tables, wall_s: wall, failure } = advance_with_progress(&mut sim, s, opts)?;
    let error = failure.map(|f| {
        format!(
            "{f}. The run stopped there; what was sampled before it is kept in {} (run.json records this \
             error). A state turns non-finite when the forces outgrow the step: lower time.particle_step_s \
             ({} {:.4e} s) or the forcing, or check the initial state",
            out.display(),
            scene.derived.step_limit_name(),
            scene.derived.step_limit_s
        )
    });

    let times = sim.world.resource::<PhaseTimes>().clone();
    let steady = sim.probe::<TimeSeries>().and_then(|t| t.steady.detected_s);
    let (start, source) = match (o.steady_state.statistics_start_s, steady) {
        (Some(t), _) => (Some(t), "scene"),
        (None, Some(t)) => (Some(t), "steady_state"),
        (None, None) => (None, "none"),
    };
    let watch = sim.probe::<TimeSeries>().map(|t| t.transport).unwrap_or_default();
    let transport = match (watch.ever_airborne, watch.died_s()) {
        (false, _) => "none",
        (true, Some(t)) => {
            eprintln!(
                "warning: transport died at t = {t:.4} s: no grain was airborne (centre more than one diameter above \
                 the bed) from then to the end ({:.4} s); statistics after it describe a bed at rest",
                sim.time_s()
            );
            "died"
        }
        (true, None) => "sustained",
    };
    let n = sim.n_grains as f64;
    let summary = RunSummary {
        name: s.name.clone(),
        saltecs_version: env!("CARGO_PKG_VERSION").to_string(),
        seed: s.grains.seed,
        grains: sim.n_grains,
        threads: opts.threads,
        particle_steps: sim.steps(),
        simulated_s: sim.time_s(),
        wall_s: wall,
        particle_steps_per_s: sim.steps() as f64 * n / wall,
        pair_list_builds: sim.world.resource::<PairList>().builds,
        grain_diameter_m: s.grains.diameter_m,
        probe_heights_m: o.probe_heights_m.clone(),
        impact_band_m: o.impact_band_m,
        bed_surface_final_m: sim.world.resource::<BedSurface>().y_m,
        steady_state_criterion: format!(
            "mean airborne count and mean total horizontal mass flux over the last {} s within {}% of each of the two {} s windows before",
            o.steady_state.window_s,
            100.0 * o.steady_state.tolerance,
            o.steady_state.window_s
        ),
        steady_state_s: steady,
        statistics_start_s: start,
        statistics_start_source: source.to_string(),
        transport: transport.to_string(),
        transport_died_s: watch.died_s(),
        airborne_final: watch.airborne_last,
        tables: tables.into_iter().collect(),
        counts: engine_counts(&sim),
        probe_mean_u_m_s: sim
            .probe::<HeightProbes>()
            .map(|p| p.counts.iter().map(|(k, &(n, su))| (k.clone(), su / n.max(1) as f64)).collect())
            .unwrap_or_default(),
        phase_seconds: Phase::ALL.iter().map(|&p| (p.name().to_string(), times.get(p))).collect(),
        error: error.clone(),
        peak_memory_bytes: crate::bench::peak_memory_bytes(),
        cpu_s: crate::bench::cpu_seconds(),
        output_folder: out.display().to_string(),
    };
    let json = serde_json::to_string_pretty(&summary).expect("summary serialises");
    crate::output::write_atomic(&out.join("run.json"), json.as_bytes())?;
    match error {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

fn engine_counts(sim: &Simulation) -> std::collections::BTreeMap<String, u64> {
    let mut c = std::collections::BTreeMap::new();
    if let Some(e) = sim.probe::<ImpactBand>() {
        c.extend(e.counts.iter().map(|(k, &n)| (format!("events/{k}"), n)));
    }
    if let Some(p) = sim.probe::<HeightProbes>() {
        c.extend(p.counts.iter().map(|(k, &(n, _))| (format!("probes/{k}"), n)));
    }
    c
}

/// How stepping a scene ended: each table's totals, the wall time [s] and,
/// when a particle step made the state non-finite, that failure.
struct Advanced {
    tables: Vec<(String, TableStats)>,
    wall_s: f64,
    failure: Option<saltecs_systems::check::NonFinite>,
}

/// Steps the scene to its end with a progress bar; flushes the probes' rows to
/// parts every `output.flush_interval_s` of wall time (so that a killed run keeps them) and
/// finishes them at the end. When a particle step makes the state
/// non-finite the run stops there, and the rows sampled before it are written
/// (flushed, not finished: a partly filled profile window would average a bad state).
fn advance_with_progress(
    sim: &mut Simulation,
    s: &saltecs_components::scenario::Scenario,
    opts: &RunOptions,
) -> Result<Advanced, String> {
    let dt_gas = s.time.particle_step_s * sim.substeps as f64;
    let gas_steps = (s.time.duration_s / dt_gas).round().max(1.0) as u64;
    let bar = if opts.progress { ProgressBar::new(gas_steps) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {msg} | eta {eta}")
            .expect("valid progress template")
            .progress_chars("=> "),
    );
    let n = sim.n_grains as f64;
    let start = Instant::now();
    let mut last_flush = Instant::now();
    let mut done = 0;
    while done < gas_steps {
        let chunk = (gas_steps - done).min(50);
        if let Err(failure) = sim.try_advance(chunk) {
            bar.finish_and_clear();
            let wall = start.elapsed().as_secs_f64();
            return Ok(Advanced { tables: sim.flush_probes()?, wall_s: wall, failure: Some(failure) });
        }
        done += chunk;
        let rate = sim.steps() as f64 * n / start.elapsed().as_secs_f64().max(1e-9);
        bar.set_position(done);
        bar.set_message(format!(
            "t = {:.4} / {:.4} s | {:.3e} particle-steps/s",
            sim.time_s(),
            s.time.duration_s,
            rate
        ));
        if last_flush.elapsed().as_secs_f64() >= s.output.flush_interval_s {
            sim.flush_probes()?;
            last_flush = Instant::now();
        }
    }
    let wall = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    Ok(Advanced { tables: sim.finish_probes()?, wall_s: wall, failure: None })
}

/// The phase table printed at the end of a run, as LAMMPS prints its timing breakdown.
pub fn phase_table(summary: &RunSummary) -> String {
    let total: f64 = summary.phase_seconds.values().sum();
    let mut s = String::from("phase        seconds    share\n");
    for (name, &secs) in &summary.phase_seconds {
        if secs > 0.0 {
            s += &format!("{name:<12} {secs:>8.3}  {:>6.1}%\n", 100.0 * secs / summary.wall_s.max(1e-12));
        }
    }
    s += &format!(
        "{:<12} {:>8.3}  {:>6.1}%  (wall {:.3} s)\n",
        "accounted",
        total,
        100.0 * total / summary.wall_s.max(1e-12),
        summary.wall_s
    );
    s
}
