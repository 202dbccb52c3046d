//! The `saltecs` command line, as a library: [`App`] runs it, with the
//! probes of a user's own crate added to every run it makes.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use crate::bench::{self, PeerBed};
use crate::components::scenario::{GasModel, Rebuild};
use crate::output::RunMetadata;
use crate::probe::{ProbeSystem, Rows, Table};
use crate::run::{RunOptions, phase_table};
use crate::scenario::{self, LoadedScenario};
use crate::sim::Simulation;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "saltecs", version, about = "Discrete-particle simulation of wind-blown sand")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone)]
struct SceneArgs {
    /// Scenario file, or a bare name under `scenarios/` (e.g. `quick`).
    scene: String,
    /// Override any scenario field: `--set path.to.field=value` (repeatable).
    #[arg(long = "set", value_name = "PATH=VALUE")]
    sets: Vec<String>,
    /// Run with a particle step above the Eq. (19) limit (sets time.allow_above_tsuji_limit).
    #[arg(long)]
    allow_large_step: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scene.
    Scenario {
        #[command(flatten)]
        scene: SceneArgs,
        /// Output folder (default: the scene's output.folder).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an existing output folder.
        #[arg(long)]
        force: bool,
        /// Worker threads (default: the machine's cores; results are the same for any count, and a
        /// busy machine falls back to one thread by itself; `--threads 1` for timing comparisons).
        #[arg(long, default_value_t = cores())]
        threads: usize,
        /// Simulated time [s] (overrides time.duration_s).
        #[arg(long)]
        duration: Option<f64>,
        /// Start from a checkpoint's state instead of the scene's initial state: a checkpoint folder,
        /// or a run folder (its newest checkpoint). The grains and box must match; physics, gas,
        /// time, contact law and output may change.
        #[arg(long = "from", value_name = "CHECKPOINT")]
        from: Option<PathBuf>,
        /// With --from: a perturbed copy, every grain's velocity components scaled by 1 + 1e-6 r
        /// (r uniform in [-1, 1) from this seed), so that copies of one state become independent runs.
        #[arg(long, value_name = "SEED", requires = "from")]
        perturb: Option<u64>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Continue a run that was killed or that ended, from its newest checkpoint.
    Resume {
        /// The run's output folder.
        out: PathBuf,
        /// Simulated time to run to [s] (default: the run's time.duration_s).
        #[arg(long)]
        duration: Option<f64>,
        /// Resume from this checkpoint folder instead of the newest.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Worker threads (default: the machine's cores; results are the same for any count).
        #[arg(long, default_value_t = cores())]
        threads: usize,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Pour the scene's bed grains in at random, let them come to rest under gravity, write the bed CSV.
    Settle {
        #[command(flatten)]
        scene: SceneArgs,
        /// The bed CSV to write (default: out/<scene name>_settled.csv).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an existing file.
        #[arg(long)]
        force: bool,
        /// Worker threads (default: the machine's cores; results are the same for any count, and a
        /// busy machine falls back to one thread by itself; `--threads 1` for timing comparisons).
        #[arg(long, default_value_t = cores())]
        threads: usize,
        /// Most simulated time [s]; fails if the bed is not at rest by then.
        #[arg(long, default_value_t = 3.0)]
        max_time: f64,
        /// No progress lines.
        #[arg(long)]
        quiet: bool,
    },
    /// Validate a scene and print the numbers that follow from it.
    Check {
        #[command(flatten)]
        scene: SceneArgs,
    },
    /// Fit the paper's distributions to a run's output; writes OUT/report/.
    Report {
        /// The run's output folder.
        out: PathBuf,
        /// Use samples from this time on [s] (default: run.json statistics_start_s, else 0).
        #[arg(long = "from", value_name = "SECONDS")]
        from: Option<f64>,
    },
    /// Two-sample KS distance of each distribution between a run and a reference run.
    Compare {
        /// The run's output folder.
        out: PathBuf,
        /// The reference run's output folder.
        reference: PathBuf,
        /// The run's samples from this time on [s] (default: its statistics_start_s).
        #[arg(long = "from", value_name = "SECONDS")]
        from: Option<f64>,
        /// The run's samples before this time [s] (default: all).
        #[arg(long, value_name = "SECONDS")]
        until: Option<f64>,
        /// The reference's samples from this time on [s] (default: its statistics_start_s).
        #[arg(long = "ref-from", value_name = "SECONDS")]
        ref_from: Option<f64>,
        /// The reference's samples before this time [s] (default: all).
        #[arg(long = "ref-until", value_name = "SECONDS")]
        ref_until: Option<f64>,
    },
    /// Run variants of a scene (the product of the --vary lists) and tabulate cost against accuracy.
    Sweep {
        #[command(flatten)]
        scene: SceneArgs,
        /// `field=v1,v2,...`; `a=1,2;b=3,4` varies a and b together (repeatable; variants are the product).
        #[arg(long = "vary", value_name = "FIELD=V1,V2,...", required = true)]
        vary: Vec<String>,
        /// The reference variant (index, label or folder; default: the one with the largest CPU time).
        #[arg(long)]
        reference: Option<String>,
        /// Sweep folder (default: out/sweep_<scene name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Replace an existing sweep folder.
        #[arg(long)]
        force: bool,
        /// Worker threads per variant.
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Variants run at once (default: cores / threads).
        #[arg(long)]
        jobs: Option<usize>,
        /// Simulated time of every variant [s] (overrides time.duration_s).
        #[arg(long)]
        duration: Option<f64>,
        /// Run nothing; measure again the variant folders an earlier sweep left in --out.
        #[arg(long)]
        analyse_only: bool,
        /// Every variant starts from this checkpoint (a checkpoint folder or a run folder), as
        /// `saltecs scenario --from` does.
        #[arg(long = "from", value_name = "CHECKPOINT")]
        from: Option<PathBuf>,
        /// With --from: N perturbed copies of every variant (`--perturb 1..N`); the tables give each
        /// measure's mean and spread over them, and the reference's copies the noise floor.
        #[arg(long = "seeds", value_name = "N", default_value_t = 1, requires = "from")]
        seeds: usize,
        /// Measure every variant from this time on [s] instead of its run.json statistics_start_s
        /// (with --analyse-only: the same runs over another window).
        #[arg(long, value_name = "SECONDS")]
        statistics_from: Option<f64>,
    },
    /// Benchmarks that print figures.
    Bench {
        #[command(subcommand)]
        which: BenchKind,
    },
}

#[derive(Subcommand)]
enum BenchKind {
    /// The granular core on the LAMMPS peer's 8000-grain bed.
    Dem {
        #[arg(long, default_value_t = 1)]
        threads: usize,
        #[arg(long, value_enum, default_value_t = PeerBed::Settled)]
        bed: PeerBed,
        /// Particle steps (the peer runs 20000).
        #[arg(long, default_value_t = 20000)]
        steps: u64,
        /// Rebuild the pair list every step instead of when grains moved half the skin.
        #[arg(long)]
        rebuild_every_step: bool,
        /// Override a field of the peer's scene, as `scenario --set`:
        /// `--set neighbour.adaptive_skin_steps=30` (repeatable).
        #[arg(long = "set", value_name = "PATH=VALUE")]
        sets: Vec<String>,
        /// Folder with the peer's beds (default: ../shared/peer).
        #[arg(long)]
        peer: Option<PathBuf>,
        /// Copies of the bed side by side, in a box as many times wider (13: 104 000 grains).
        #[arg(long, default_value_t = 1)]
        copies: usize,
        /// All `--threads` against one thread and against the machine's ceiling
        /// (as many one-thread copies at once) in the same run: calls of 10 gas
        /// steps rotate between the three, and the speed-ups per round are
        /// reported (quartiles), steady against a machine whose speed drifts.
        /// `--steps` is shared by the two sides: each runs half of it.
        #[arg(long)]
        against_one: bool,
        /// Every call on all `--threads`, without the thread chooser (which a
        /// run keeps, and which moves calls to one thread in slow minutes):
        /// the threads' own figure in a run of its own.
        #[arg(long)]
        fixed_pool: bool,
        /// With `--against-one`: the third call of each round runs all
        /// threads without this part of the hand-out, instead of the copies,
        /// and its speed-up is reported (what the part gives, in the same seconds).
        #[arg(long, value_enum, requires = "against_one")]
        without: Option<LeverArg>,
    },
    /// A paper-like coupled step (grains, gas, probes writing Parquet): particle-steps per second.
    Coupled {
        /// The scene (default: case1).
        #[arg(long, default_value = "case1")]
        scene: String,
        /// Gas model (default: the scene's).
        #[arg(long, value_enum)]
        gas: Option<GasArg>,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Make the box this many times wider, with grains and gas columns to match (1e5 grains: 12.5).
        /// Repeated (`--scale 1 --scale 12.5 --scale 125`): the sizes in one process, their
        /// timed steps in turn, round after round (`--rounds`), so that the machine's drift
        /// falls on every size alike; rates per round and the sizes' ratios are reported.
        #[arg(long, default_values_t = [1.0])]
        scale: Vec<f64>,
        /// With several `--scale`: rounds, each about one gas step of the largest size's grains for every size.
        #[arg(long, default_value_t = 15)]
        rounds: usize,
        /// Gas steps before timing (the splash gets going).
        #[arg(long, default_value_t = 500)]
        warmup: u64,
        /// Gas steps to time (10 particle steps each).
        #[arg(long, default_value_t = 200)]
        steps: u64,
        /// The timed gas steps alternate, one with this part of the step and
        /// one without, and each side's seconds are reported with their
        /// ratio (what the part gives, in the same minutes and state).
        #[arg(long, value_enum)]
        without: Option<LeverArg>,
    },
    /// The gas solve of the gridded models on the paper's 75 x 100 grid, alone and coupled.
    Gas {
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Gas steps to time (each 10 particle steps when coupled).
        #[arg(long, default_value_t = 200)]
        steps: u64,
        /// Folder with the peer's beds (default: ../shared/peer).
        #[arg(long)]
        peer: Option<PathBuf>,
    },
}

/// Parts of the step that `bench dem --against-one --without` and `bench coupled --without` switch off.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum LeverArg {
    /// Phases handed to the spinning workers directly, not through rayon's queues.
    Team,
    /// Threads' ranges of the pair passes cut at equal pairs, not equal grains.
    Weights,
    /// The next particle step's first half kick and drift done by the fused
    /// forces-and-kick pass, not by a pass of their own.
    DriftAhead,
    /// The pair kernel's and the force pass's threads' ranges cut at the same grain.
    AlignCuts,
    /// The last pieces in each thread's range a quarter of the others' size (pair kernel, fused forces pass).
    EndPieces,
    /// The pair-list build's parallel parts handed to the spinning workers, not through rayon's queues.
    BuildTeam,
    /// The pair kernel's and the fused forces pass's threads' ranges moved at each pair-list build by what the threads took from each other's ranges since the last.
    Rebalance,
    /// The pair kernel's touch test and contact law in AVX-512 where the CPU has it, not AVX2.
    Avx512,
    /// The pair kernel and the force sums ask for the lines they will gather ahead (prefetch).
    Prefetch,
}

impl LeverArg {
    fn lever(self) -> saltecs_systems::par::Lever {
        match self {
            LeverArg::Team => saltecs_systems::par::Lever::Team,
            LeverArg::Weights => saltecs_systems::par::Lever::Weights,
            LeverArg::DriftAhead => saltecs_systems::par::Lever::DriftAhead,
            LeverArg::AlignCuts => saltecs_systems::par::Lever::AlignCuts,
            LeverArg::EndPieces => saltecs_systems::par::Lever::EndPieces,
            LeverArg::BuildTeam => saltecs_systems::par::Lever::BuildTeam,
            LeverArg::Rebalance => saltecs_systems::par::Lever::Rebalance,
            LeverArg::Avx512 => saltecs_systems::par::Lever::Avx512,
            LeverArg::Prefetch => saltecs_systems::par::Lever::Prefetch,
        }
    }
}

/// Gas model names for the command line.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum GasArg {
    Column,
    SimplecKEpsilon,
    LogProfile,
    None,
}

impl From<GasArg> for GasModel {
    fn from(g: GasArg) -> GasModel {
        match g {
            GasArg::Column => GasModel::Column,
            GasArg::SimplecKEpsilon => GasModel::SimplecKEpsilon,
            GasArg::LogProfile => GasModel::LogProfile,
            GasArg::None => GasModel::None,
        }
    }
}

fn load(args: &SceneArgs, extra: &[String]) -> Result<LoadedScenario, String> {
    let path = scenario::resolve_path(&args.scene);
    let mut sets = args.sets.clone();
    if args.allow_large_step {
        sets.push("time.allow_above_tsuji_limit=true".into());
    }
    sets.extend_from_slice(extra);
    let scene = scenario::load(&path, &sets).map_err(|e| e.to_string())?;
    if scene.scenario.time.allow_above_tsuji_limit && scene.scenario.time.particle_step_s > scene.derived.step_limit_s {
        eprintln!(
            "warning: time.particle_step_s = {:e} s exceeds the {} {:.4e} s; contacts are under-resolved",
            scene.scenario.time.particle_step_s,
            scene.derived.step_limit_name(),
            scene.derived.step_limit_s
        );
    }
    Ok(scene)
}

/// The machine's cores (at least 1).
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn print_check(scene: &LoadedScenario) {
    let s = &scene.scenario;
    let d = &scene.derived;
    let dt = s.time.particle_step_s;
    println!("scene `{}` is valid", s.name);
    println!("grain mass m_p                     {:.4e} kg", d.mass_kg);
    println!("moment of inertia I_p              {:.4e} kg m^2", d.inertia_kg_m2);
    match d.law {
        crate::components::ContactLaw::Linear => {
            println!("contact law                        linear spring-dashpot, k = {} N/m", s.contact.stiffness_n_m);
            println!("normal damping eta                 {:.4e} N s/m", d.eta_n_s_m);
            println!("tangential damping                 {:.4e} N s/m", d.eta_t_n_s_m);
        }
        crate::components::ContactLaw::HertzMindlin(h) => {
            println!(
                "contact law                        Hertz-Mindlin, (4/3) E* = {:.4e} Pa, 8 G* = {:.4e} Pa",
                h.normal_pa, h.tangential_pa
            );
            println!("Tsuji's damping alpha              {:.4}", h.alpha);
            println!(
                "contact durations below            at {} m/s (contact.reference_impact_speed_m_s)",
                s.contact.reference_impact_speed_m_s.unwrap_or(10.0)
            );
        }
    }
    println!("restitution particle-wall (m_p)    {:.4}", d.restitution_wall);
    println!("restitution particle-pair (m_p/2)  {:.4}", d.restitution_pair);
    println!(
        "contact duration particle-wall     {:.4e} s ({:.1} steps)",
        d.contact_time_wall_s,
        d.steps_per_wall_contact(dt)
    );
    println!(
        "contact duration particle-pair     {:.4e} s ({:.1} steps)",
        d.contact_time_pair_s,
        d.steps_per_pair_contact(dt)
    );
    if d.law == crate::components::ContactLaw::Linear {
        println!("Eq. (19) limit (pi/5) sqrt(m_p/k)  {:.4e} s (particle step {:e} s)", d.tsuji_limit_s, dt);
    } else {
        println!("step limit (wall contact / 5)      {:.4e} s (particle step {:e} s)", d.step_limit_s, dt);
    }
    println!(
        "gas step                           {:.4e} s ({} particle steps)",
        s.time.gas_step_s(),
        s.time.substeps_per_gas_step
    );
    if s.physics.gas != GasModel::None {
        let g = &s.gas;
        println!("gas model                          {:?}", s.physics.gas);
        println!("friction velocity sqrt(tau/rho)    {:.4} m/s", (g.top_shear_stress_pa / g.density_kg_m3).sqrt());
        println!("roughness length y0                {:.4e} m", scenario::roughness_length(s));
        if s.physics.gas != GasModel::LogProfile {
            let nx = if s.physics.gas == GasModel::Column { 1 } else { g.nx };
            println!(
                "gas grid                           {nx} x {} cells of {:.4e} m x {:.4e} m",
                g.ny,
                s.domain.width_m / nx as f64,
                s.domain.height_m / g.ny as f64
            );
        }
    }
}

fn print_run(sum: &crate::run::RunSummary) {
    println!(
        "{}: {} grains, {} particle steps, {:.4} s simulated in {:.2} s wall, {:.3e} particle-steps/s ({} thread{})",
        sum.name,
        sum.grains,
        sum.particle_steps,
        sum.simulated_s,
        sum.wall_s,
        sum.particle_steps_per_s,
        sum.threads,
        if sum.threads == 1 { "" } else { "s" }
    );
    print!("{}", phase_table(sum));
    println!("output: {}", sum.output_folder);
}

/// A user's probes, added to every run the command line makes.
type AddProbes = Box<dyn FnOnce(&mut Simulation, &Path, &RunMetadata) -> Result<(), String>>;

/// The `saltecs` command line with a user's own probes: a `main` of a few
/// lines in the user's crate gets `scenario`, `resume`, `sweep` (its
/// variants are runs of the same binary), `report`, `check` and the rest,
/// every run writing the user's tables beside the built-in ones.
///
/// ```no_run
/// use std::sync::Arc;
/// use saltecs::arrow::array::{Float64Array, UInt64Array};
/// use saltecs::arrow::datatypes::{DataType, Field, Schema};
/// use saltecs::bevy_ecs::system::InMut;
/// use saltecs::probe::{Grains, Rows, Sampling, Table};
///
/// /// How many mobile grains are more than 1 cm above the bed, at each sample.
/// fn high(mut rows: InMut<Rows>, g: Grains) {
///     let n = g.mobile().filter(|&k| g.z_above_bed(k) > 0.01).count() as u64;
///     rows.push(vec![Arc::new(Float64Array::from(vec![g.time_s()])), Arc::new(UInt64Array::from(vec![n]))]);
/// }
///
/// fn main() -> std::process::ExitCode {
///     let cols = Schema::new(vec![
///         Field::new("time_s", DataType::Float64, false),
///         Field::new("grains", DataType::UInt64, false),
///     ]);
///     saltecs::App::new().probe(Table::new("high", cols, Sampling::AtSamples), high).run()
/// }
/// ```
#[derive(Default)]
pub struct App {
    probes: Vec<(Table, ProbeSystem)>,
}

impl App {
    pub fn new() -> App {
        App::default()
    }

    /// Adds a probe: its table and its system (see [`crate::probe`]).
    pub fn probe<M>(
        mut self,
        table: Table,
        system: impl bevy_ecs::system::IntoSystem<bevy_ecs::system::InMut<'static, Rows>, (), M>,
    ) -> App {
        self.probes.push((table, Box::new(bevy_ecs::system::IntoSystem::into_system(system))));
        self
    }

    /// Parses the command line and runs it; errors go to stderr and a failure exit code.
    pub fn run(self) -> ExitCode {
        // Started by mpirun: the run is split over its ranks (see `crate::mpi`).
        #[cfg(feature = "mpi")]
        let _mpi = match crate::mpi::launched().then(crate::mpi::init).transpose() {
            Ok(u) => u,
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::FAILURE;
            }
        };
        match self.run_with(Cli::parse()) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        }
    }

    /// The user's tables (name and columns), as `check` prints them.
    fn describe_tables(&self) {
        for (t, _) in &self.probes {
            let cols: Vec<&str> = t.schema().fields().iter().map(|f| f.name().as_str()).collect();
            println!("user table `{}` ({:?}): {}", t.name(), t.sampling(), cols.join(", "));
        }
    }

    /// The closure that adds the user's probes to a run.
    fn add_probes(self) -> AddProbes {
        Box::new(move |sim: &mut Simulation, out: &Path, meta: &RunMetadata| {
            self.probes.into_iter().try_for_each(|(table, system)| sim.add_table_boxed(table, system, out, meta))
        })
    }

    fn run_with(self, cli: Cli) -> Result<(), String> {
        // Under mpirun with more than one rank the other commands would run
        // whole on every rank, each writing the same output.
        let ranks = crate::ranks::rank_and_size().1;
        if ranks > 1
            && !matches!(cli.command, Command::Bench { .. } | Command::Scenario { .. } | Command::Resume { .. })
        {
            return Err(format!(
                "under mpirun with {ranks} ranks only `saltecs scenario`, `resume` and `bench` are split over the \
                 ranks; run this command without mpirun (or with -np 1)"
            ));
        }
        match cli.command {
            Command::Check { scene } => {
                let scene = load(&scene, &[])?;
                // The initial state too (bed CSV, overlaps): `check` passes
                // exactly what `scenario` would start.
                let grains = crate::init::initial_state(&scene.scenario, &scene.base_dir)?;
                print_check(&scene);
                let source = scene.scenario.grains.bed_csv.as_deref().unwrap_or("generated lattice");
                println!("initial state                      {} grains ({source})", grains.len());
                self.describe_tables();
            }
            Command::Scenario { scene, out, force, threads, duration, from, perturb, quiet } => {
                let extra: Vec<String> = duration.map(|d| format!("time.duration_s={d}")).into_iter().collect();
                let scene = load(&scene, &extra)?;
                let opts = RunOptions { out, force, threads, progress: !quiet };
                // A run stopped by SIGTERM or Ctrl-C writes a checkpoint first (only runs: elsewhere a signal stops at once).
                crate::run::catch_stop_signals();
                let add = self.add_probes();
                let sum = match from {
                    Some(ck) => crate::run::branch_scene_with(&scene, &ck, perturb, &opts, add)?,
                    None => crate::run::run_scene_with(&scene, &opts, add)?,
                };
                if crate::ranks::is_rank_zero() {
                    print_run(&sum);
                }
            }
            Command::Resume { out, duration, checkpoint, threads, quiet } => {
                let opts = crate::run::ResumeOptions { duration_s: duration, checkpoint, threads, progress: !quiet };
                crate::run::catch_stop_signals();
                let sum = crate::run::resume_run_with(&out, &opts, self.add_probes())?;
                if crate::ranks::is_rank_zero() {
                    print_run(&sum);
                }
            }
            Command::Settle { scene, out, force, threads, max_time, quiet } => {
                run_settle(&scene, out, force, threads, max_time, quiet)?
            }
            Command::Sweep {
                scene,
                vary,
                reference,
                out,
                force,
                threads,
                jobs,
                duration,
                analyse_only,
                from,
                seeds,
                statistics_from,
            } => {
                let exe = std::env::current_exe().map_err(|e| format!("cannot find the saltecs binary: {e}"))?;
                let axes = vary.iter().map(|v| crate::sweep::parse_vary(v)).collect::<Result<Vec<_>, _>>()?;
                let mut sets = scene.sets.clone();
                if scene.allow_large_step {
                    sets.push("time.allow_above_tsuji_limit=true".into());
                }
                sets.extend(duration.map(|d| format!("time.duration_s={d}")));
                let path = scenario::resolve_path(&scene.scene);
                let base = scenario::load(&path, &sets).map_err(|e| e.to_string())?;
                let out = out.unwrap_or_else(|| PathBuf::from(format!("out/sweep_{}", base.scenario.name)));
                let opts = crate::sweep::SweepOptions {
                    scene: path,
                    sets,
                    axes,
                    reference,
                    out,
                    force,
                    threads,
                    jobs,
                    exe,
                    analyse_only,
                    from,
                    copies: seeds,
                    statistics_from_s: statistics_from,
                };
                let summary = crate::sweep::run_sweep(&opts)?;
                print!("{}", crate::sweep::markdown(&summary));
                println!("\nwritten to {} (sweep.parquet, sweep.json, summary.md)", opts.out.display());
            }
            Command::Report { out, .. } if out.join("sweep.json").exists() => {
                let r = crate::report::pareto::sweep_report(&out)?;
                println!("sweep report: {} variants; written to {}", r.variants, r.report_dir.display());
            }
            Command::Report { out, from } => {
                let r = crate::report::run_report(&out, from)?;
                println!(
                    "report `{}`: {} fits, {} without samples, from t >= {} s ({:?}); written to {}",
                    r.name,
                    r.fits.len(),
                    r.no_samples.len(),
                    r.start_s,
                    r.start_source,
                    r.report_dir.display()
                );
            }
            Command::Compare { out, reference, from, until, ref_from, ref_until } => {
                use crate::report::compare::{Window, compare};
                let rows =
                    compare(&out, Window { from, until }, &reference, Window { from: ref_from, until: ref_until })?;
                let name =
                    |p: &std::path::Path| p.file_name().map_or("run".into(), |n| n.to_string_lossy().into_owned());
                print!("{}", crate::report::compare::markdown(&rows, &name(&out), &name(&reference)));
            }
            Command::Bench { which } => run_bench(which)?,
        }
        Ok(())
    }
}

/// `saltecs settle`: pours the bed, lets it come to rest, writes the CSV and says what it measured.
fn run_settle(
    scene: &SceneArgs,
    out: Option<PathBuf>,
    force: bool,
    threads: usize,
    max_time: f64,
    quiet: bool,
) -> Result<(), String> {
    let scene = load(scene, &[])?;
    let out = out.unwrap_or_else(|| PathBuf::from(format!("out/{}_settled.csv", scene.scenario.name)));
    let mut opts = crate::settle::SettleOptions::new(out);
    opts.force = force;
    opts.threads = threads;
    opts.max_time_s = max_time;
    opts.progress = !quiet;
    let sum = crate::settle::settle_scene(&scene, &opts)?;
    let d = scene.scenario.grains.diameter_m;
    println!(
        "{}: {} grains poured up to y = {:.4e} m, at rest from {:.4} s (stopped at {:.4} s, {} particle steps, \
             {:.2} s wall)",
        scene.scenario.name, sum.grains, sum.pour_top_m, sum.rest_s, sum.simulated_s, sum.particle_steps, sum.wall_s
    );
    println!("rest criterion            {}", sum.criterion.describe());
    println!("fastest grain             {:.3e} m/s", sum.max_speed_m_s);
    println!("kinetic energy            {:.3e} of its peak {:.3e} J", sum.ke_fraction, sum.peak_ke_j);
    println!("bed surface               {:.4e} m ({:.2} d)", sum.bed_surface_m, sum.bed_surface_m / d);
    println!("solid fraction            {:.4}", sum.solid_fraction);
    println!("contacts per grain        {:.3} (grain-grain)", sum.contacts_per_grain);
    println!("grains on the wall        {}", sum.wall_grains);
    println!("deepest overlap           {:.3e} d", sum.deepest_overlap_frac);
    println!("written to {}", sum.out.display());
    let rel = crate::settle::relative_to(&sum.out, &scene.base_dir);
    println!("use it in the scene: grains: (bed_csv: Some(\"{}\"), ...)", rel.display());
    Ok(())
}

/// A benchmark's MPI line: the ranks and the slowest rank's time in the
/// exchanges [s] of its wall time [s] (nothing when the bed was not split).
fn print_ranks(ranks: usize, exchange_s: f64, wall_s: f64, note: &str) {
    if ranks > 1 || exchange_s > 0.0 {
        println!(
            "MPI ranks                 {ranks} (exchanges {exchange_s:.3} s, {:.1}% of the slowest rank's wall time{note})",
            100.0 * exchange_s / wall_s
        );
    }
}

/// `saltecs bench ...`: runs the benchmark and prints its figures.
fn run_bench(which: BenchKind) -> Result<(), String> {
    match which {
        BenchKind::Dem {
            threads,
            bed,
            steps,
            rebuild_every_step,
            sets,
            peer,
            copies,
            against_one,
            fixed_pool,
            without,
        } => {
            let peer = bench::find_peer_dir(peer.as_deref())?;
            let rebuild = if rebuild_every_step { Rebuild::EveryStep } else { Rebuild::WhenMoved };
            let run = bench::PeerRun { peer: &peer, bed, rebuild, sets: &sets, copies };
            if against_one {
                let lever = without.map(LeverArg::lever);
                let a = bench::dem_against_one(&run, threads, steps, lever)?;
                println!(
                    "bench dem --against-one: bed {bed:?} x {copies}, {} grains, {} rounds of 10 gas steps, {threads} threads against 1",
                    a.grains, a.rounds
                );
                println!("{:<12} {:>12} {:>12}", "phase", format!("{threads} threads"), "1 thread");
                for (name, all, one) in &a.phase_seconds {
                    println!("  {name:<10} {all:>10.3} s {one:>10.3} s");
                }
                let q = |[lo, mid, hi]: [f64; 3]| format!("{lo:.3} {mid:.3} {hi:.3}");
                println!("quartiles over the rounds (lower, median, upper):");
                println!("  speed-up of {threads} threads over 1              {}", q(a.speedup_quartiles));
                if let (Some(c), Some(s)) = (a.ceiling_quartiles, a.share_quartiles) {
                    println!("  ceiling: {threads} one-thread copies at once over 1 {}", q(c));
                    println!("  share of the ceiling's gain the threads took  {}", q(s));
                }
                if let (Some(l), Some(w)) = (a.lever_quartiles, without) {
                    println!("  speed-up of {threads} threads with {w:?} over without  {}", q(l));
                }
                if let Some([lo, mid, hi]) = a.transfer_quartiles {
                    let ns = |x: f64| x * 1e9;
                    println!(
                        "  a cache line between two cores, one way [ns]  {:.0} {:.0} {:.0}",
                        ns(lo),
                        ns(mid),
                        ns(hi)
                    );
                    if let Some((near, far)) = a.speedup_by_transfer {
                        println!(
                            "  speed-up in the rounds of the nearer and farther half of transfers  {near:.3} {far:.3}"
                        );
                    }
                    if let Some((near, far)) = a.ceiling_by_transfer {
                        println!("  the copies' ceiling in the same two halves  {near:.3} {far:.3}");
                    }
                }
                print_hand_out(&a.hand_out, threads, a.all_steps, a.all_wall_s);
                println!("particle_steps_per_s_all={:.4e}", a.all_rate);
                println!("particle_steps_per_s_one={:.4e}", a.one_rate);
                println!("speedup_median={:.4}", a.speedup_quartiles[1]);
                if let Some(c) = a.ceiling_quartiles {
                    println!("ceiling_median={:.4}", c[1]);
                }
                if let Some(l) = a.lever_quartiles {
                    println!("lever_median={:.4}", l[1]);
                }
                if let Some(t) = a.transfer_quartiles {
                    println!("line_transfer_ns_median={:.1}", t[1] * 1e9);
                }
                return Ok(());
            }
            let b = bench::dem(&run, threads, steps, fixed_pool)?;
            if !crate::ranks::is_rank_zero() {
                return Ok(()); // rank 0 prints the whole bed's figures
            }
            println!(
                "bench dem: bed {bed:?} x {copies}, {} grains, {} steps, {threads} thread(s), rebuild {rebuild:?}",
                b.grains, b.steps
            );
            print_ranks(b.ranks, b.exchange_s, b.wall_s, "");
            println!("wall time                 {:.3} s", b.wall_s);
            println!(
                "mean contacts per grain   {:.3} (grain-grain, as LAMMPS contact/atom)",
                b.mean_pair_contacts_per_grain
            );
            println!("pair-list builds          {}", b.pair_list_builds);
            println!("pairs in the list         {} ({:.2} per grain)", b.pairs, b.pairs as f64 / b.grains as f64);
            if let Some((on_all, calls)) = b.chooser_calls {
                println!("thread chooser            {on_all} of {calls} calls on all threads, the rest on one");
            }
            for (name, secs) in &b.phase_seconds {
                println!("  {name:<10} {secs:>8.3} s  {:>5.1}%", 100.0 * secs / b.wall_s);
            }
            match b.peak_memory_bytes {
                Some(m) => println!(
                    "peak memory               {:.1} MiB ({:.0} B per grain)",
                    m as f64 / 1048576.0,
                    m as f64 / b.grains as f64
                ),
                None => println!("peak memory               unknown"),
            }
            if let Some(h) = &b.hand_out {
                print_hand_out(h, threads, b.steps, b.wall_s);
            }
            println!("particle_steps_per_s={:.4e}", b.particle_steps_per_s);
        }
        BenchKind::Coupled { scene, gas, threads, scale, rounds, warmup, steps, without } => {
            let scene = scenario::load(&scenario::resolve_path(&scene), &[]).map_err(|e| e.to_string())?;
            let model = gas.map(GasModel::from).unwrap_or(scene.scenario.physics.gas);
            if scale.len() > 1 {
                if without.is_some() {
                    return Err("bench coupled: --without takes one --scale".into());
                }
                let b = bench::coupled_sizes(&scene, model, threads, &scale, warmup, rounds)?;
                print_sizes(&b, &scene.scenario.name, model, threads, warmup);
                return Ok(());
            }
            let b = bench::coupled(&scene, model, threads, scale[0], warmup, steps, without.map(LeverArg::lever))?;
            if !crate::ranks::is_rank_zero() {
                return Ok(()); // rank 0 prints the whole bed's figures
            }
            println!(
                "bench coupled: {} ({model:?}), {} grains, {} gas cells, {} gas steps after {warmup}, {threads} thread(s)",
                scene.scenario.name, b.grains, b.cells, b.gas_steps
            );
            print_ranks(b.ranks, b.exchange_s, b.wall_s, "; no probes");
            println!("airborne at start         {}", b.airborne_at_start);
            println!("wall time                 {:.3} s", b.wall_s);
            println!(
                "pair-list builds          {} ({:.3} per particle step)",
                b.pair_list_builds,
                b.pair_list_builds as f64 / (10 * b.gas_steps) as f64
            );
            for (name, secs) in &b.phase_seconds {
                println!("  {name:<10} {secs:>8.3} s  {:>5.1}%", 100.0 * secs / b.wall_s);
            }
            if let Some(m) = b.peak_memory_bytes {
                println!(
                    "peak memory               {:.1} MiB ({:.0} B per grain)",
                    m as f64 / 1048576.0,
                    m as f64 / b.grains as f64
                );
            }
            if let (Some(sides), Some(w)) = (&b.lever_sides, without) {
                println!("with and without {w:?}, alternate gas steps (s; without over with):");
                println!(
                    "  {:<10} {:>8.3} {:>8.3}  {:.3}",
                    "wall",
                    sides.wall_s[0],
                    sides.wall_s[1],
                    sides.wall_s[1] / sides.wall_s[0]
                );
                for (name, [on, off]) in &sides.phase_seconds {
                    println!("  {name:<10} {on:>8.3} {off:>8.3}  {:.3}", off / on);
                }
            }
            println!("particle_steps_per_s={:.4e}", b.particle_steps_per_s);
        }
        BenchKind::Gas { threads, steps, peer } => {
            let peer = bench::find_peer_dir(peer.as_deref())?;
            for model in [GasModel::Column, GasModel::SimplecKEpsilon] {
                let b = bench::gas(&peer, model, threads, steps)?;
                println!("bench gas: {model:?}, {} cells, {steps} gas steps, {threads} thread(s)", b.cells);
                println!(
                    "  gas alone        {:.3e} s per gas step per cell ({:.3e} s per step)",
                    b.seconds_per_step_per_cell,
                    b.seconds_per_step_per_cell * b.cells as f64
                );
                println!("  coupled bed      {:.3e} particle-steps/s", b.coupled_particle_steps_per_s);
                for (name, share) in &b.coupled_phase_share {
                    println!("    {name:<10} {:>5.1}%", 100.0 * share);
                }
            }
        }
    }
    Ok(())
}

/// Where `threads` threads' time went over `steps` particle steps in
/// `wall_s` seconds ([`bench::HandOut`]): what the losses of a parallel step
/// are, as times rather than a speed-up that the machine's minutes move.
fn print_hand_out(h: &bench::HandOut, threads: usize, steps: u64, wall_s: f64) {
    if h.phases == 0 {
        println!("hand-out: no phase went to a team of spinning workers");
        return;
    }
    let (us, steps) = (1e6, steps.max(1) as f64);
    let spinners = (threads - 1) as f64;
    let idle = h.spinner_s - h.spinner_work_s;
    println!(
        "hand-out on {threads} threads: {:.2} phases per particle step, {:.1} us each on the leader",
        h.phases as f64 / steps,
        us * h.phase_s / h.phases as f64
    );
    println!(
        "  leader's wait for the others at phase ends   {:.2} us per phase ({:.1}% of the wall time)",
        us * h.leader_wait_s / h.phases as f64,
        100.0 * h.leader_wait_s / wall_s
    );
    println!(
        "  other threads in the team {:.1}% of the wall time: working {:.1}%, idle {:.1}% ({:.1} us per particle step)",
        100.0 * h.spinner_s / spinners / wall_s,
        100.0 * h.spinner_work_s / spinners / wall_s,
        100.0 * idle / spinners / wall_s,
        us * idle / spinners / steps
    );
    println!(
        "  spinners that left the team, idle over {:.0} us    {} (asked back {} times)",
        1e6 * saltecs_systems::par::SPIN_IDLE_LIMIT_S,
        h.spinner_leaves,
        h.recalls
    );
    if h.ranged_passes > 0 {
        let per = |x: u64| x as f64 / h.ranged_passes as f64;
        println!(
            "  passes in ranges of pieces {:.2} per particle step, {:.1} pieces each; taken from another's range {:.2} (from lower ranges {:.2}, higher {:.2})",
            h.ranged_passes as f64 / steps,
            per(h.ranged_pieces),
            per(h.pieces_from_lower + h.pieces_from_higher),
            per(h.pieces_from_lower),
            per(h.pieces_from_higher)
        );
    }
}

/// `bench coupled` at several sizes: each size's rate in quartiles over the
/// rounds, and each size over the first in the same round (quartiles).
fn print_sizes(b: &bench::SizeRounds, name: &str, model: GasModel, threads: usize, warmup: u64) {
    let rounds = b.rates.first().map_or(0, Vec::len);
    println!(
        "bench coupled: {name} ({model:?}), {} sizes in one process, {rounds} rounds after {warmup} gas steps, {threads} thread(s)",
        b.scales.len()
    );
    let q = |v: Vec<f64>| {
        let [a, m, c] = bench::quartiles(v);
        format!("{m:.4e} (quartiles {a:.4e} {c:.4e})")
    };
    let mut medians = Vec::new();
    for k in 0..b.scales.len() {
        println!(
            "scale={} grains={} gas_steps_a_round={} particle_steps_per_s={}",
            b.scales[k],
            b.grains[k],
            b.gas_steps[k],
            q(b.rates[k].clone())
        );
        medians.push(bench::quartiles(b.rates[k].clone())[1]);
    }
    for k in 1..b.scales.len() {
        let ratio: Vec<f64> = b.rates[k].iter().zip(&b.rates[0]).map(|(x, y)| x / y).collect();
        let [a, m, c] = bench::quartiles(ratio);
        println!("scale={} over scale={}, round by round: {m:.3} (quartiles {a:.3} {c:.3})", b.scales[k], b.scales[0]);
    }
    let (lo, hi) = medians.iter().fold((f64::MAX, 0.0f64), |(lo, hi), &m| (lo.min(m), hi.max(m)));
    println!(
        "medians: slowest {lo:.3e}, fastest {hi:.3e}: the slowest is {:.1}% below the fastest",
        100.0 * (1.0 - lo / hi)
    );
}
