//! Running a scene to its end: output folder, time series, progress, summary.

use std::path::PathBuf;
use std::time::Instant;

use bevy_ecs::prelude::*;
use indicatif::{ProgressBar, ProgressStyle};
use saltecs_components::*;
use saltecs_systems::OuterSet;
use saltecs_systems::writeback::sample_due;

use crate::output::{RunMetadata, TimeSeries, create_run_dir, record_timeseries};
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
    pub timeseries_rows: u64,
    /// Wall time per phase [s].
    pub phase_seconds: std::collections::BTreeMap<String, f64>,
    pub output_folder: String,
}

/// Runs a scene from its initial state to `time.duration_s`.
pub fn run_scene(scene: &LoadedScenario, opts: &RunOptions) -> Result<RunSummary, String> {
    let s = &scene.scenario;
    let out = opts.out.clone().unwrap_or_else(|| PathBuf::from(&s.output.folder));
    let grains = crate::init::initial_state(s, &scene.base_dir)?;
    create_run_dir(&out, opts.force)?;
    std::fs::write(out.join("scenario.ron"), &scene.text).map_err(|e| format!("cannot write scenario.ron: {e}"))?;
    let meta = RunMetadata { scenario_ron: scene.text.clone(), seed: s.grains.seed };

    let mut sim = Simulation::new(scene, &grains, opts.threads)?;
    sim.world.insert_resource(TimeSeries::new(&out, &meta, s.grains.diameter_m)?);
    sim.outer_mut().add_systems(record_timeseries.in_set(OuterSet::Probe).run_if(sample_due));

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
        sim.advance(chunk);
        done += chunk;
        {
            let rate = sim.steps() as f64 * n / start.elapsed().as_secs_f64().max(1e-9);
            bar.set_position(done);
            bar.set_message(format!(
                "t = {:.4} / {:.4} s | {:.3e} particle-steps/s",
                sim.time_s(),
                s.time.duration_s,
                rate
            ));
        }
        // Finished parts survive a killed run: flush at least every 10 s.
        if last_flush.elapsed().as_secs() >= 10 {
            flush_timeseries(&mut sim)?;
            last_flush = Instant::now();
        }
    }
    let wall = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    flush_timeseries(&mut sim)?;
    let ts = sim.world.resource::<TimeSeries>();
    let rows = ts.writer.rows();
    let times = sim.world.resource::<PhaseTimes>().clone();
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
        timeseries_rows: rows,
        phase_seconds: Phase::ALL.iter().map(|&p| (p.name().to_string(), times.get(p))).collect(),
        output_folder: out.display().to_string(),
    };
    let json = serde_json::to_string_pretty(&summary).expect("summary serialises");
    std::fs::write(out.join("run.json"), json).map_err(|e| format!("cannot write run.json: {e}"))?;
    Ok(summary)
}

fn flush_timeseries(sim: &mut Simulation) -> Result<(), String> {
    let mut ts = sim.world.resource_mut::<TimeSeries>();
    if let Some(e) = ts.error.take() {
        return Err(e);
    }
    ts.flush()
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
