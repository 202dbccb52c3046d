//! Running a scene to its end: output folder, time series, progress, summary.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use saltecs_components::*;

use crate::checkpoint::{Checkpoint, Lineage};
use crate::output::{RunMetadata, create_run_dir};
use crate::probe::TableStats;
use crate::probes::{EVENTS, EventsState, HeightProbesState, PROBES, TIMESERIES, TimeSeriesState};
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
    /// The newest checkpoint the run wrote (`saltecs resume` continues from it).
    pub checkpoint: Option<String>,
    /// The checkpoint a branch started from, its time in its own run and how its gas started.
    pub branched_from: Option<crate::checkpoint::BranchOrigin>,
    /// How often the run was resumed from a checkpoint.
    pub resumes: u32,
}

/// Runs a scene from its initial state to `time.duration_s`.
pub fn run_scene(scene: &LoadedScenario, opts: &RunOptions) -> Result<RunSummary, String> {
    run_scene_with(scene, opts, |_, _, _| Ok(()))
}

/// Runs a scene like [`run_scene`], after `add_probes` has added the caller's
/// own probes (`sim.add_table(...)`, see `examples/custom_probe.rs`) next to the built-in ones.
pub fn run_scene_with(
    scene: &LoadedScenario,
    opts: &RunOptions,
    add_probes: impl FnOnce(&mut Simulation, &std::path::Path, &RunMetadata) -> Result<(), String>,
) -> Result<RunSummary, String> {
    run_from(scene, opts, Start::Fresh, add_probes)
}

/// Where a run's state comes from.
enum Start {
    /// The scene's initial state.
    Fresh,
    /// A checkpoint of this run (its folder): continued bit for bit.
    Resume(Box<Checkpoint>, PathBuf),
    /// A checkpoint of another run: the scene's physics from its state.
    Branch(Box<Checkpoint>, crate::checkpoint::BranchOrigin),
}

/// Runs `scene` from the state of a checkpoint (a checkpoint folder, or a run
/// folder's newest one) into a new output folder: the grains, their contacts
/// and the gas (when the gas model and grid are the same; else the log law
/// above the measured bed) are the checkpoint's, the clock starts at 0. The
/// grains and the box must be the checkpoint's: `domain`, `grains.diameter_m`,
/// `grains.density_kg_m3` and `top` may not change, and `bottom_wall` only
/// from smooth to rough (the grains touching it are then held from the start); physics,
/// gas, time, contact law, neighbour search and output may. With `perturb`,
/// a copy: every mobile grain's velocity components are scaled by
/// `1 + 1e-6 r`, r uniform in [-1, 1) from that seed ([`PERTURBATION`]).
pub fn branch_scene_with(
    scene: &LoadedScenario,
    from: &Path,
    perturb: Option<u64>,
    opts: &RunOptions,
    add_probes: impl FnOnce(&mut Simulation, &std::path::Path, &RunMetadata) -> Result<(), String>,
) -> Result<RunSummary, String> {
    let (dir, mut ck) = crate::checkpoint::read(from)?;
    if let Some(seed) = perturb {
        perturb_velocities(&mut ck.store, seed);
    }
    let changed = branch_changes(scene, &dir, &ck)?;
    if ck.store.len() != (scene.scenario.grains.bed_count + scene.scenario.grains.launched_count) as usize {
        eprintln!(
            "note: the branch has the checkpoint's {} grains; the scene's grains.bed_count and launched_count \
             describe an initial state it does not make",
            ck.store.len()
        );
    }
    let origin = crate::checkpoint::BranchOrigin {
        checkpoint: dir.display().to_string(),
        time_s: ck.manifest.clock.time_s,
        step: ck.manifest.clock.step,
        gas_start: String::new(),
        perturbation_seed: perturb,
        changed: changed.iter().map(|(p, a, b)| format!("{p}: {a} -> {b}")).collect(),
    };
    run_from(scene, opts, Start::Branch(Box::new(ck), origin), add_probes)
}

/// The relative size of a copy's velocity perturbation ([`branch_scene_with`]):
/// far below anything measured, and grown by the collisions' chaos to
/// independent trajectories within milliseconds (`results/tradeoff/`
/// measures how soon), while the state stays the checkpoint's steady state.
pub const PERTURBATION: f64 = 1e-6;

/// Scales every mobile grain's velocity components by `1 + PERTURBATION r`,
/// r uniform in [-1, 1) from `seed`, in grain-id order (so that the copy
/// does not depend on the store's order).
fn perturb_velocities(store: &mut saltecs_components::GrainStore, seed: u64) {
    let mut rng = crate::init::Rng::new(seed);
    let mut order: Vec<usize> = (0..store.len()).collect();
    order.sort_by_key(|&k| store.id[k]);
    for k in order {
        let (a, b) = (rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
        if !store.is_fixed(k) {
            store.vel[k].x *= 1.0 + PERTURBATION * a;
            store.vel[k].y *= 1.0 + PERTURBATION * b;
        }
    }
}

/// The scenario fields a branch of `ck` under `scene` changes, as `(path,
/// old, new)`; refused when one of them is the box or the grains'.
pub fn branch_changes(
    scene: &LoadedScenario,
    dir: &Path,
    ck: &Checkpoint,
) -> Result<Vec<(String, String, String)>, String> {
    let old = crate::checkpoint::scene_of(ck)?;
    let changed = crate::checkpoint::differences(&old, &scene.scenario);
    use saltecs_components::scenario::BottomWall;
    if old.bottom_wall == BottomWall::Rough && scene.scenario.bottom_wall == BottomWall::Smooth {
        return Err(format!(
            "cannot branch from `{}`: bottom_wall is Rough there and Smooth in this scene; the grains a rough wall \
             holds cannot be let go (a branch may make a smooth wall rough, not the reverse)",
            dir.display()
        ));
    }
    const FIXED: [&str; 4] = ["domain.", "grains.diameter_m", "grains.density_kg_m3", "top"];
    if let Some((path, a, b)) = changed.iter().find(|(p, _, _)| FIXED.iter().any(|f| p.starts_with(f))) {
        return Err(format!(
            "cannot branch from `{}`: {path} is {a} there and {b} in this scene; a branch keeps the checkpoint's \
             grains and box (domain, grains.diameter_m, grains.density_kg_m3, top; a smooth bottom_wall may \
             become rough) and may change physics, gas, time, contact, neighbour and output",
            dir.display()
        ));
    }
    Ok(changed)
}

/// How to resume a run.
#[derive(Clone, Debug)]
pub struct ResumeOptions {
    /// Simulated time to run to [s] (default: the run's `time.duration_s`).
    pub duration_s: Option<f64>,
    /// The checkpoint to resume from (default: the run folder's newest).
    pub checkpoint: Option<PathBuf>,
    pub threads: usize,
    pub progress: bool,
}

/// Continues the run in `out` from its newest checkpoint (or
/// `opts.checkpoint`) to its end, or to `opts.duration_s`: the tables
/// continue where the checkpoint left them (the parts written after it are
/// replaced), so every sample is in them once; the result is the
/// uninterrupted run's, bit for bit. A run that ended can be resumed with a
/// longer duration; with its own it is finished again, unchanged.
pub fn resume_run_with(
    out: &Path,
    opts: &ResumeOptions,
    add_probes: impl FnOnce(&mut Simulation, &std::path::Path, &RunMetadata) -> Result<(), String>,
) -> Result<RunSummary, String> {
    let scene_path = out.join("scenario.ron");
    if !scene_path.exists() {
        return Err(format!("`{}` is not a saltecs run folder: it has no scenario.ron", out.display()));
    }
    let sets: Vec<String> = opts.duration_s.map(|d| format!("time.duration_s={d}")).into_iter().collect();
    let scene = crate::scenario::load(&scene_path, &sets).map_err(|e| e.to_string())?;
    #[allow(unused_mut)]
    let mut from = opts.checkpoint.clone().unwrap_or_else(|| out.to_path_buf());
    #[cfg(feature = "mpi")]
    if crate::mpi::active() && opts.checkpoint.is_none() {
        // Split over MPI ranks: each rank its own, the newest all ranks wrote.
        from = crate::mpi::agreed_checkpoint(out)?;
    }
    let (dir, ck) = crate::checkpoint::read(&from)?;
    let old = crate::checkpoint::scene_of(&ck)?;
    let changed: Vec<_> = crate::checkpoint::differences(&old, &scene.scenario)
        .into_iter()
        .filter(|(p, _, _)| p != "time.duration_s")
        .collect();
    if let Some((path, a, b)) = changed.first() {
        return Err(format!(
            "checkpoint `{}` was written under another scene than the run's scenario.ron: {path} is {a} there and \
             {b} here; resume the run that wrote it, or start this scene from it with `saltecs scenario SCENE --from {}`",
            dir.display(),
            dir.display()
        ));
    }
    let t = ck.manifest.clock.time_s;
    if scene.scenario.time.duration_s + 0.5 * scene.scenario.time.gas_step_s() < t {
        return Err(format!(
            "the checkpoint is at t = {t} s, past --duration {} s: pass a longer --duration",
            scene.scenario.time.duration_s
        ));
    }
    let run = RunOptions { out: Some(out.to_path_buf()), force: false, threads: opts.threads, progress: opts.progress };
    run_from(&scene, &run, Start::Resume(Box::new(ck), dir), add_probes)
}

/// Resumes the run in `out` with the built-in probes only ([`resume_run_with`]).
pub fn resume_run(out: &Path, opts: &ResumeOptions) -> Result<RunSummary, String> {
    resume_run_with(out, opts, |_, _, _| Ok(()))
}

/// The run's state from its start (a fresh scene, a branch or a resume),
/// its lineage and the wall time it had already spent [s]; a new run's
/// folder is made here (a resume writes into its own).
fn start_run(
    scene: &LoadedScenario,
    opts: &RunOptions,
    start: &Start,
    out: &Path,
) -> Result<(Simulation, Lineage, f64), String> {
    let s = &scene.scenario;
    Ok(match start {
        Start::Fresh => {
            let grains = crate::init::initial_state(s, &scene.base_dir)?;
            make_run_dir(out, opts.force)?;
            (Simulation::new_in_process(scene, &grains, opts.threads)?, Lineage::default(), 0.0)
        }
        Start::Branch(ck, origin) => {
            let (sim, gas_start) = simulation_from_checkpoint(scene, ck, true, opts.threads)?;
            make_run_dir(out, opts.force)?;
            let origin = crate::checkpoint::BranchOrigin { gas_start, ..origin.clone() };
            eprintln!(
                "branch from {} (t = {:.4} s there): gas from the {}",
                origin.checkpoint, origin.time_s, origin.gas_start
            );
            (sim, Lineage { branched_from: Some(origin), resumes: 0 }, 0.0)
        }
        Start::Resume(ck, dir) => {
            let (sim, _) = simulation_from_checkpoint(scene, ck, false, opts.threads)?;
            let c = ck.manifest.clock;
            if crate::ranks::is_rank_zero() {
                eprintln!("resume from {} (t = {:.4} s, particle step {})", dir.display(), c.time_s, c.step);
            }
            let mut lineage = ck.manifest.lineage.clone();
            lineage.resumes += 1;
            (sim, lineage, ck.manifest.wall_s)
        }
    })
}

/// [`Simulation::from_checkpoint`], split over the MPI ranks when mpirun
/// started this process (see `crate::mpi::from_checkpoint`).
fn simulation_from_checkpoint(
    scene: &LoadedScenario,
    ck: &Checkpoint,
    branch: bool,
    threads: usize,
) -> Result<(Simulation, String), String> {
    #[cfg(feature = "mpi")]
    if crate::mpi::active() {
        return crate::mpi::from_checkpoint(scene, ck, branch, threads);
    }
    if ck.manifest.decomposition.is_some() {
        return Err(
            "this checkpoint is one MPI rank's of a split run: resume it under mpirun with as many ranks".into()
        );
    }
    Simulation::from_checkpoint(scene, ck, branch, threads)
}

/// The run's folder ([`create_run_dir`]); split over MPI ranks, rank 0
/// makes it, and every rank fails if it could not.
fn make_run_dir(out: &Path, force: bool) -> Result<(), String> {
    let made = if crate::ranks::is_rank_zero() { create_run_dir(out, force) } else { Ok(()) };
    if crate::ranks::any(made.is_err()) {
        return Err(made
            .err()
            .unwrap_or_else(|| format!("rank 0 could not make the output folder `{}`", out.display())));
    }
    Ok(())
}

fn run_from(
    scene: &LoadedScenario,
    opts: &RunOptions,
    start: Start,
    add_probes: impl FnOnce(&mut Simulation, &std::path::Path, &RunMetadata) -> Result<(), String>,
) -> Result<RunSummary, String> {
    let s = &scene.scenario;
    let out = opts.out.clone().unwrap_or_else(|| PathBuf::from(&s.output.folder));
    let (mut sim, lineage, wall_before) = start_run(scene, opts, &start, &out)?;
    if crate::ranks::is_rank_zero() {
        crate::output::write_atomic(&out.join("scenario.ron"), scene.text.as_bytes())?;
    }
    let meta = RunMetadata {
        scenario_ron: scene.text.clone(),
        seed: s.grains.seed,
        branched_from: lineage.branched_from.as_ref().map(|b| b.checkpoint.clone()),
    };
    let o = &s.output;
    crate::probes::add_builtin_probes(&mut sim, s, &out, &meta)?;
    add_probes(&mut sim, &out, &meta)?;
    if let Start::Resume(ck, dir) = &start {
        sim.load_stress(ck.manifest.stress.as_ref())
            .and_then(|()| sim.load_tables(&ck.manifest.tables))
            .map_err(|e| format!("cannot resume from `{}`: {e}", dir.display()))?;
    }
    let keeper = CheckpointKeeper { out: out.clone(), scenario_ron: scene.text.clone(), lineage: lineage.clone() };
    let resumed = matches!(start, Start::Resume(..));
    let Advanced { tables, wall_s: wall, failure, checkpoint, stopped_by } =
        advance_with_progress(&mut sim, s, opts, &keeper, wall_before, !resumed)?;
    let stopped = stopped_by.map(|sig| {
        format!(
            "stopped by {sig} at t = {:.4} s with a checkpoint ({}); `saltecs resume {}` continues the run",
            sim.time_s(),
            checkpoint.as_ref().map_or("none".into(), |p| p.display().to_string()),
            out.display()
        )
    });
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

    let error = error.or(stopped);
    let times = sim.world.resource::<PhaseTimes>().clone();
    let series = sim.table_state::<TimeSeriesState>(TIMESERIES).cloned();
    let steady = series.as_ref().and_then(|t| t.steady.detected_s);
    let steady_branch = match &start {
        Start::Branch(ck, origin) => branch_of_steady_state(ck, origin),
        _ => false,
    };
    let (start, source) = match (o.steady_state.statistics_start_s, steady) {
        (Some(t), _) => (Some(t), "scene"),
        // The checkpoint was at its steady state and the physics did not change: it holds from the start.
        (None, _) if steady_branch => (Some(0.0), "branch_of_steady_state"),
        (None, Some(t)) => (Some(t), "steady_state"),
        (None, None) => (None, "none"),
    };
    let watch = series.map(|t| t.transport).unwrap_or_default();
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
    // The whole bed's counts, memory and CPU time (split over MPI ranks,
    // every rank's, on rank 0, which writes run.json).
    let grains = crate::ranks::total_grains(&sim);
    let peak = crate::ranks::summed_memory(crate::bench::peak_memory_bytes());
    let cpu = Some(crate::ranks::sum(crate::bench::cpu_seconds().unwrap_or(0.0))).filter(|&c| c > 0.0);
    let probes: BTreeMap<String, (u64, f64)> = sim
        .table_state::<HeightProbesState>(PROBES)
        .map(|p| p.counts.clone().into_iter().collect())
        .unwrap_or_default();
    let mine = serde_json::json!({ "counts": engine_counts(&sim), "probes": probes });
    let (mut counts, mut probe_counts) = (BTreeMap::<String, u64>::new(), BTreeMap::<String, (u64, f64)>::new());
    for r in crate::ranks::gather_json(&mine).unwrap_or_default() {
        let c: BTreeMap<String, u64> = serde_json::from_value(r["counts"].clone()).unwrap_or_default();
        for (k, v) in c {
            *counts.entry(k).or_default() += v;
        }
        let p: BTreeMap<String, (u64, f64)> = serde_json::from_value(r["probes"].clone()).unwrap_or_default();
        for (k, (n, su)) in p {
            let e = probe_counts.entry(k).or_default();
            (e.0, e.1) = (e.0 + n, e.1 + su);
        }
    }
    let n = grains as f64;
    let summary = RunSummary {
        name: s.name.clone(),
        saltecs_version: env!("CARGO_PKG_VERSION").to_string(),
        seed: s.grains.seed,
        grains,
        threads: opts.threads,
        particle_steps: sim.steps(),
        simulated_s: sim.time_s(),
        wall_s: wall,
        particle_steps_per_s: sim.steps() as f64 * n / wall.max(1e-9),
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
        counts,
        probe_mean_u_m_s: probe_counts.iter().map(|(k, &(n, su))| (k.clone(), su / n.max(1) as f64)).collect(),
        phase_seconds: Phase::ALL.iter().map(|&p| (p.name().to_string(), times.get(p))).collect(),
        error: error.clone(),
        peak_memory_bytes: peak,
        cpu_s: cpu,
        output_folder: out.display().to_string(),
        checkpoint: checkpoint.map(|p| p.display().to_string()),
        branched_from: lineage.branched_from.clone(),
        resumes: lineage.resumes,
    };
    if crate::ranks::is_rank_zero() {
        let json = serde_json::to_string_pretty(&summary).expect("summary serialises");
        crate::output::write_atomic(&out.join("run.json"), json.as_bytes())?;
    }
    match error {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

fn engine_counts(sim: &Simulation) -> std::collections::BTreeMap<String, u64> {
    let mut c = std::collections::BTreeMap::new();
    if let Some(e) = sim.table_state::<EventsState>(EVENTS) {
        c.extend(e.counts.iter().map(|(k, &n)| (format!("events/{k}"), n)));
    }
    if let Some(p) = sim.table_state::<HeightProbesState>(PROBES) {
        c.extend(p.counts.iter().map(|(k, &(n, _))| (format!("probes/{k}"), n)));
    }
    c
}

/// The signal that asked the run to stop (0: none): set by the handlers of
/// [`catch_stop_signals`], read between chunks of gas steps.
static STOP_SIGNAL: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(0);

#[cfg(unix)]
extern "C" fn on_stop_signal(sig: libc::c_int) {
    use std::sync::atomic::Ordering;
    // A second signal while the first is handled: stop at once (as without a handler).
    if STOP_SIGNAL.swap(sig, Ordering::SeqCst) != 0 {
        unsafe { libc::_exit(128 + sig) };
    }
}

/// From now on SIGTERM (what batch systems send before they kill a job at
/// its time limit) and SIGINT (Ctrl-C) make a run write a checkpoint, flush
/// its tables and `run.json`, and stop at the end of its current chunk of
/// gas steps (under a second for the committed scenes); a second signal
/// stops it at once. The command line installs them; a program that embeds
/// saltecs may.
pub fn catch_stop_signals() {
    #[cfg(unix)]
    unsafe {
        let handler = on_stop_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        libc::signal(libc::SIGTERM, handler);
        libc::signal(libc::SIGINT, handler);
    }
}

fn stop_signal() -> Option<&'static str> {
    match STOP_SIGNAL.load(std::sync::atomic::Ordering::SeqCst) {
        0 => None,
        #[cfg(unix)]
        libc::SIGTERM => Some("SIGTERM"),
        #[cfg(unix)]
        libc::SIGINT => Some("SIGINT"),
        _ => Some("a signal"),
    }
}

/// How stepping a scene ended: each table's totals, the wall time [s] (of
/// the whole run, across resumes), the newest checkpoint and, when a
/// particle step made the state non-finite, that failure.
struct Advanced {
    tables: Vec<(String, TableStats)>,
    wall_s: f64,
    failure: Option<saltecs_systems::check::NonFinite>,
    checkpoint: Option<PathBuf>,
    /// The signal that stopped the run before its end, if one did.
    stopped_by: Option<&'static str>,
}

/// Writes a run's checkpoints (after flushing the probes, so that the
/// checkpoint's part counters hold every row sampled before it).
struct CheckpointKeeper {
    out: PathBuf,
    scenario_ron: String,
    lineage: Lineage,
}

impl CheckpointKeeper {
    fn write(&self, sim: &mut Simulation, wall_s: f64) -> Result<PathBuf, String> {
        sim.flush_probes()?;
        #[allow(unused_mut)]
        let mut ck = sim.checkpoint(&self.scenario_ron, wall_s, &self.lineage);
        #[cfg(feature = "mpi")]
        if crate::mpi::active() {
            // Each rank its own, in `rank-<r>/checkpoints/`.
            ck.manifest.decomposition = Some(crate::mpi::save(sim));
            return crate::checkpoint::write(&crate::mpi::rank_dir(&self.out), &ck);
        }
        crate::checkpoint::write(&self.out, &ck)
    }
}

/// A branch whose checkpoint had reached its steady state (the run that
/// wrote it had detected it, or its scene set a statistics start at or
/// before the checkpoint) and that changed nothing but output, duration, the
/// initial-state fields and the pair list's reach and rebuild policy (every
/// contact is found at any of those: they change when the list is rebuilt
/// and the order the pairs are summed in, so the round-off, not the physics).
fn branch_of_steady_state(ck: &Checkpoint, origin: &crate::checkpoint::BranchOrigin) -> bool {
    let detected = ck
        .manifest
        .tables
        .iter()
        .any(|t| t.table == TIMESERIES && t.state.pointer("/steady/detected_s").is_some_and(|v| !v.is_null()));
    let declared = crate::checkpoint::scene_of(ck).ok().and_then(|s| s.output.steady_state.statistics_start_s);
    let steady = detected || declared.is_some_and(|t| t <= ck.manifest.clock.time_s);
    let inert = |c: &String| {
        [
            "output.",
            "neighbour.",
            "time.duration_s",
            "name",
            "grains.bed_count",
            "grains.bed_csv",
            "grains.launched_count",
            "grains.seed",
            "grains.launch_",
        ]
        .iter()
        .any(|p| c.starts_with(p))
    };
    steady && origin.changed.iter().all(inert)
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
    keeper: &CheckpointKeeper,
    wall_before_s: f64,
    checkpoint_at_start: bool,
) -> Result<Advanced, String> {
    let dt_gas = sim.time_steps().gas_step_s();
    let gas_steps = (s.time.duration_s / dt_gas).round().max(1.0) as u64;
    let mut done = (sim.steps() / sim.time_steps().substeps_per_gas_step as u64).min(gas_steps);
    let bar =
        if opts.progress && crate::ranks::is_rank_zero() { ProgressBar::new(gas_steps) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {msg} | eta {eta}")
            .expect("valid progress template")
            .progress_chars("=> "),
    );
    bar.set_position(done);
    // The whole bed's grains (split over MPI ranks, every rank's own: the
    // slabs hold unequal shares).
    let n = crate::ranks::total_grains(sim) as f64;
    let start = Instant::now();
    let wall = |start: Instant| wall_before_s + start.elapsed().as_secs_f64();
    let (steps0, mut last_flush, mut last_ck) = (sim.steps(), Instant::now(), Instant::now());
    // A run killed before its first timed checkpoint resumes from its start.
    let mut checkpoint = if checkpoint_at_start { Some(keeper.write(sim, wall(start))?) } else { None };
    while done < gas_steps {
        let chunk = (gas_steps - done).min(50);
        if let Err(failure) = sim.try_advance(chunk) {
            bar.finish_and_clear();
            return Ok(Advanced {
                tables: sim.flush_probes()?,
                wall_s: wall(start),
                failure: Some(failure),
                checkpoint,
                stopped_by: None,
            });
        }
        done += chunk;
        let rate = (sim.steps() - steps0) as f64 * n / start.elapsed().as_secs_f64().max(1e-9);
        bar.set_position(done);
        bar.set_message(format!(
            "t = {:.4} / {:.4} s | {:.3e} particle-steps/s",
            sim.time_s(),
            s.time.duration_s,
            rate
        ));
        // Split over MPI ranks the ranks decide together (a signal or a
        // clock reaches them at different gas steps).
        let sig = stop_signal();
        if crate::ranks::any(sig.is_some()) {
            let sig = sig.unwrap_or("a signal to another rank");
            checkpoint = Some(keeper.write(sim, wall(start))?);
            bar.finish_and_clear();
            let tables = sim.flush_probes()?;
            return Ok(Advanced { tables, wall_s: wall(start), failure: None, checkpoint, stopped_by: Some(sig) });
        }
        if crate::ranks::any(done < gas_steps && last_ck.elapsed().as_secs_f64() >= s.output.checkpoint_interval_s) {
            checkpoint = Some(keeper.write(sim, wall(start))?);
            (last_ck, last_flush) = (Instant::now(), Instant::now());
        } else if last_flush.elapsed().as_secs_f64() >= s.output.flush_interval_s {
            sim.flush_probes()?;
            last_flush = Instant::now();
        }
    }
    // The last checkpoint before the probes finish: a resume with a longer
    // duration continues the windows they would close early.
    checkpoint = Some(keeper.write(sim, wall(start))?);
    bar.finish_and_clear();
    Ok(Advanced { tables: sim.finish_probes()?, wall_s: wall(start), failure: None, checkpoint, stopped_by: None })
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
