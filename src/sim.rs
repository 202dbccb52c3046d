//! A run: the World (grains as entities, resources), its schedules and its
//! thread pools. One gas step is the `Step` schedule (`systems::schedule`,
//! which reads top to bottom): the gas solve and the coupling it freezes,
//! the particle substeps, then write-back, measure, probes, output. Which
//! features a scene has is [`plugins`].

use bevy_ecs::prelude::*;
use bevy_ecs::schedule::ScheduleLabel;
use saltecs_components::scenario::{BottomWall, GasModel, Rebuild, Scenario};
use saltecs_components::*;
use saltecs_systems as sys;

use crate::scenario::{Derived, LoadedScenario};

/// Label of the one-system schedule that writes the store back on demand.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
struct WritebackNow;

pub struct Simulation {
    pub world: World,
    /// One gas step (the particle-step schedule is the `SubstepSchedule` resource it runs).
    step: Schedule,
    writeback: Schedule,
    pool: rayon::ThreadPool,
    /// A one-thread pool beside `pool` when that has more, and which of the
    /// two the steps run on (results are the same on either, bit for bit).
    solo: Option<(rayon::ThreadPool, ThreadChooser)>,
    /// Which of the two pools the calls run on (the chooser's pick by default).
    pool_choice: PoolChoice,
    /// Grain count.
    pub n_grains: usize,
}

/// Kernel parameters of a scene.
pub fn dem_params(s: &Scenario, d: &Derived) -> DemParams {
    DemParams {
        k_n_m: s.contact.stiffness_n_m,
        eta_n_s_m: d.eta_n_s_m,
        eta_t_n_s_m: d.eta_t_n_s_m,
        mu: s.contact.friction_coefficient,
        gravity_m_s2: DVec2::new(0.0, -s.physics.gravity_m_s2),
        width_m: s.domain.width_m,
        height_m: s.domain.height_m,
        skin_m: s.neighbour.skin_fraction * s.grains.diameter_m,
        rebuild_every_step: s.neighbour.rebuild == Rebuild::EveryStep,
        adaptive_skin_steps: s.neighbour.adaptive_skin_steps as f64,
        law: d.law,
    }
}

/// The features of a scene, as plugins of the step: the granular core and
/// sampling always, then the wall kind, the gas model, its coupling and
/// closure, and the Magnus force and fluid torque when they are on. A
/// feature the scene does not use is not here, and schedules nothing.
pub fn plugins(s: &Scenario) -> Vec<Box<dyn sys::Plugin>> {
    use saltecs_components::scenario::TurbulenceOrigin;
    let mut p: Vec<Box<dyn sys::Plugin>> = vec![Box::new(sys::Dem), Box::new(sys::SampleInstants)];
    if s.bottom_wall == BottomWall::Rough {
        p.push(Box::new(sys::RoughWall));
    }
    match s.physics.gas {
        GasModel::None => {}
        // Magnus and the torque are switches inside its one per-grain force system.
        GasModel::LogProfile => p.push(Box::new(sys::LogProfileWind)),
        // Solved beside the particle steps, by `sys::run_substeps`: no
        // system in `GasSet::Solve`.
        GasModel::Column | GasModel::SimplecKEpsilon if s.gas.solve_beside_particles => {}
        GasModel::Column => p.push(Box::new(sys::ColumnGas)),
        GasModel::SimplecKEpsilon => p.push(Box::new(sys::SimplecGas)),
    }
    if s.physics.gas.is_gridded() {
        p.push(Box::new(sys::Coupling));
        if crate::scenario::turbulence_origin(s) == TurbulenceOrigin::BedSurface {
            p.push(Box::new(sys::BedSurfaceClosure));
        }
        if s.physics.magnus {
            p.push(Box::new(sys::Magnus));
        }
        if s.physics.fluid_torque {
            p.push(Box::new(sys::FluidTorque));
        }
    }
    p
}

impl Simulation {
    /// Spawns the grains and builds the schedules; computes the forces at t = 0.
    pub fn new(scene: &LoadedScenario, grains: &[GrainState], threads: usize) -> Result<Simulation, String> {
        Simulation::new_with(scene, grains, threads, &[], |_| {})
    }

    /// [`Simulation::new`], or this rank's part of it when mpirun started
    /// this process (a build with the `mpi` feature; see `crate::mpi`).
    pub fn new_in_process(scene: &LoadedScenario, grains: &[GrainState], threads: usize) -> Result<Simulation, String> {
        #[cfg(feature = "mpi")]
        if crate::mpi::active() {
            return crate::mpi::decomposed(scene, grains, threads);
        }
        Simulation::new(scene, grains, threads)
    }

    /// [`Simulation::new`] with features beyond the scene's (`extra`, added
    /// after its own plugins) and `init`, which sees the world once the
    /// grains are in it, before the schedules are built and the forces at
    /// t = 0 computed (an MPI rank's decomposition starts there).
    pub fn new_with(
        scene: &LoadedScenario,
        grains: &[GrainState],
        threads: usize,
        extra: &[&dyn sys::Plugin],
        init: impl FnOnce(&mut World),
    ) -> Result<Simulation, String> {
        let s = &scene.scenario;
        let mut world = World::new();
        let params = dem_params(s, &scene.derived);
        let mut store = GrainStore::default();
        let density = s.grains.density_kg_m3;
        for g in grains {
            let props = GrainProps::sphere(density, g.diameter_m);
            let (m, inertia) = (props.mass_kg, props.inertia_kg_m2);
            store.entity.push(Entity::PLACEHOLDER);
            store.id.push(g.id);
            store.pos.push(g.pos);
            store.vel.push(if g.fixed { DVec2::ZERO } else { g.vel });
            store.omega.push(if g.fixed { 0.0 } else { g.omega });
            store.radius.push(0.5 * g.diameter_m);
            store.mass.push(m);
            store.inv_mass.push(if g.fixed { 0.0 } else { 1.0 / m });
            store.inv_inertia.push(if g.fixed { 0.0 } else { 1.0 / inertia });
        }
        let n = store.len();
        store.force = vec![DVec2::ZERO; n];
        store.torque = vec![0.0; n];
        store.wall_shear = vec![0.0; n];
        store.contacts = vec![0; n];
        store.pos_at_build = store.pos.clone();
        spawn_entities(&mut world, &mut store, density);
        world.insert_resource(store);
        world.insert_resource(PairList::default());
        world.insert_resource(params.clone());
        world.insert_resource(Clock::default());
        world.insert_resource(StepStats::default());
        world.insert_resource(NeighbourState { max_reach_frac2: 0.0, force_rebuild: true, ..Default::default() });
        world.insert_resource(SampleClock { interval_s: s.output.sample_interval_s, next_s: 0.0 });

        init(&mut world);
        // The bed surface at t = 0: the initial wind's log law starts there.
        let ranks = world.get_resource::<RankSums>().copied();
        let bed = sys::measure::measure_bed_over(world.resource::<GrainStore>(), &params, 0.0, ranks.as_ref());
        world.insert_resource(bed);
        if s.physics.gas.is_gridded() {
            world.insert_resource(initial_gas(scene, world.resource::<GrainStore>(), bed.y_m, ranks.as_ref()));
            world.insert_resource(CouplingLedger::default());
        }
        let mut sim = Simulation::assemble(world, scene, threads, extra)?;
        // The force sets of one particle step without its drift and kick, fluid forces included.
        let Simulation { world, pool, .. } = &mut sim;
        world.insert_resource(sys::SetupPass);
        world.insert_resource(sys::PhaseClock(std::time::Instant::now()));
        pool.install(|| world.resource_scope(|world, mut sub: Mut<sys::SubstepSchedule>| sub.0.run(world)));
        world.remove_resource::<sys::SetupPass>();
        // After the set-up, so that its wall force (counted by the first kick) is not counted twice.
        sim.world.insert_resource(WallLedger::default());
        Ok(sim)
    }

    /// The parts every run has, whatever its state came from: the resources
    /// that follow from the scene alone, the schedules and the thread pools.
    fn assemble(
        mut world: World,
        scene: &LoadedScenario,
        threads: usize,
        extra: &[&dyn sys::Plugin],
    ) -> Result<Simulation, String> {
        let s = &scene.scenario;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .build()
            .map_err(|e| format!("cannot start {threads} threads: {e}"))?;
        world.insert_resource(sys::check::Health::default());
        world.insert_resource(PhaseTimes::default());
        world.insert_resource(TimeSteps::of(&s.time));
        world.insert_resource(sys::PhaseClock(std::time::Instant::now()));
        let model = s.physics.gas;
        if model != GasModel::None {
            world.insert_resource(gas_params(scene));
        }
        if model.is_gridded() {
            world.insert_resource(sys::fluid::DragLinearisation::default());
        }
        let mut schedules = sys::schedules();
        for p in plugins(s) {
            p.build(&mut schedules);
        }
        for p in extra {
            p.build(&mut schedules);
        }
        let sys::Schedules { step, mut substep } = schedules;
        // The core's pass fused, then taken apart as far as the other features need.
        world.insert_resource(sys::Core::Fused);
        world.insert_resource(sys::integrate::DriftAhead::default());
        sys::fit_core(&mut substep, &mut world)?;
        world.insert_resource(sys::SubstepSchedule(substep));
        let mut writeback = Schedule::new(WritebackNow);
        writeback.add_systems(sys::writeback::write_back);
        let n_grains = world.resource::<GrainStore>().len();
        Ok(Simulation {
            world,
            step,
            writeback,
            solo: (threads > 1).then(|| {
                let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("one thread starts");
                (one, ThreadChooser::new(threads))
            }),
            pool,
            pool_choice: PoolChoice::Chooser,
            n_grains,
        })
    }

    /// A run from a checkpoint's state. `Resume` continues the run that wrote
    /// it, bit for bit: its clocks, ledgers and counters carry on (the
    /// caller restores the probes with [`Simulation::load_tables`] and the
    /// stress sums with [`Simulation::load_stress`]). `Branch` starts a new
    /// run under `scene` from the grains, contacts and (when the gas model
    /// and grid are the same) gas of the checkpoint, with its clock, ledgers
    /// and phase times at zero; a changed gas model or grid starts as the
    /// log law above the measured bed. Under the checkpoint's own scene a
    /// branch steps as the run would have gone on, bit for bit (its clock
    /// apart). Returns how the gas started.
    pub fn from_checkpoint(
        scene: &LoadedScenario,
        ck: &crate::checkpoint::Checkpoint,
        branch: bool,
        threads: usize,
    ) -> Result<(Simulation, String), String> {
        Simulation::from_checkpoint_with(scene, ck, branch, threads, &[], |_| {})
    }

    /// [`Simulation::from_checkpoint`] with features beyond the scene's and
    /// an `init` that sees the world before the schedules are built (as
    /// [`Simulation::new_with`]).
    pub fn from_checkpoint_with(
        scene: &LoadedScenario,
        ck: &crate::checkpoint::Checkpoint,
        branch: bool,
        threads: usize,
        extra: &[&dyn sys::Plugin],
        init: impl FnOnce(&mut World),
    ) -> Result<(Simulation, String), String> {
        let s = &scene.scenario;
        let m = &ck.manifest;
        let mut world = World::new();
        let params = dem_params(s, &scene.derived);
        let mut store = ck.store.clone();
        store.entity = vec![Entity::PLACEHOLDER; store.len()];
        let gridded = s.physics.gas.is_gridded();
        // The fluid force arrays exist exactly when a gridded gas model runs.
        let n = store.len();
        if gridded && store.fluid_force.len() != n {
            (store.fluid_force, store.fluid_torque) = (vec![DVec2::ZERO; n], vec![0.0; n]);
        } else if !gridded {
            (store.fluid_force, store.fluid_torque) = (Vec::new(), Vec::new());
        }
        if branch && s.bottom_wall == BottomWall::Rough {
            // A smooth wall made rough holds the grains that touch it from the
            // start, as a run's set-up does (a rough checkpoint holds them already).
            let held = sys::integrate::hold_on_rough_wall_kernel(&mut store);
            if held > 0 {
                eprintln!("branch to a rough wall: the {held} grains touching it are held from the start");
            }
        }
        spawn_entities(&mut world, &mut store, s.grains.density_kg_m3);
        let pairs = PairList::from_parts(ck.pairs.clone(), if branch { 0 } else { m.pair_list_builds })?;
        let mut neighbour = m.neighbour;
        let mut gas_start = String::from("none");
        if branch {
            // A new skin or step changes how far each grain may move before a
            // rebuild: the next step builds the list anew (the history is kept).
            let old = crate::checkpoint::scene_of(ck)?;
            if old.neighbour != s.neighbour || old.time.particle_step_s != s.time.particle_step_s {
                neighbour.force_rebuild = true;
            }
            world.insert_resource(Clock::default());
            world.insert_resource(SampleClock { interval_s: s.output.sample_interval_s, next_s: 0.0 });
            world.insert_resource(StepStats::default());
            world.insert_resource(WallLedger::default());
        } else {
            world.insert_resource(m.clock);
            world.insert_resource(m.sample_clock);
            world.insert_resource(m.step_stats);
            world.insert_resource(m.wall_ledger);
        }
        // The bed as last measured (the prescribed wind of `LogProfile` stands on it), at its time in the branch's clock.
        let bed = if branch { BedSurface { time_s: m.bed.time_s - m.clock.time_s, ..m.bed } } else { m.bed };
        if gridded {
            let fresh = initial_gas(scene, &store, bed.y_m, None);
            let same = ck.gas.as_ref().is_some_and(|g| {
                crate::checkpoint::gas_shape(g) == crate::checkpoint::gas_shape(&fresh)
                    && ck_model(ck) == Some(s.physics.gas)
            });
            match (&ck.gas, same) {
                (Some(g), true) => {
                    world.insert_resource(g.clone());
                    gas_start = "checkpoint".into();
                }
                _ if !branch => {
                    return Err("the checkpoint's gas field does not fit the scene's gas model and grid".into());
                }
                _ => {
                    world.insert_resource(fresh);
                    gas_start = format!("log law above the bed at y = {:.4e} m", bed.y_m);
                }
            }
            let ledger = if branch { CouplingLedger::default() } else { m.coupling_ledger.unwrap_or_default() };
            world.insert_resource(ledger);
        }
        world.insert_resource(bed);
        world.insert_resource(store);
        world.insert_resource(pairs);
        world.insert_resource(params);
        world.insert_resource(neighbour);
        init(&mut world);
        let mut sim = Simulation::assemble(world, scene, threads, extra)?;
        if !branch {
            sim.world.insert_resource(m.phase_times.clone());
        }
        Ok((sim, gas_start))
    }

    /// The whole state, for a checkpoint (after the probes were flushed).
    pub fn checkpoint(
        &self,
        scenario_ron: &str,
        wall_s: f64,
        lineage: &crate::checkpoint::Lineage,
    ) -> crate::checkpoint::Checkpoint {
        use crate::checkpoint::*;
        let w = &self.world;
        let mut store = w.resource::<GrainStore>().clone();
        store.entity.clear();
        let pairs = w.resource::<PairList>();
        let gas = w.get_resource::<GasField>().cloned();
        let manifest = Manifest {
            format: FORMAT.into(),
            format_version: FORMAT_VERSION,
            saltecs_version: env!("CARGO_PKG_VERSION").into(),
            scenario_ron: scenario_ron.into(),
            grains: store.len(),
            pairs: pairs.len(),
            clock: *w.resource::<Clock>(),
            sample_clock: *w.resource::<SampleClock>(),
            neighbour: *w.resource::<NeighbourState>(),
            step_stats: *w.resource::<StepStats>(),
            bed: *w.resource::<BedSurface>(),
            wall_ledger: *w.resource::<WallLedger>(),
            coupling_ledger: w.get_resource::<CouplingLedger>().copied(),
            phase_times: w.resource::<PhaseTimes>().clone(),
            pair_list_builds: pairs.builds,
            gas: gas.as_ref().map(|g| GasGrid {
                nx: g.nx,
                ny: g.ny,
                dx_m: g.dx_m,
                dy_m: g.dy_m,
                bed_surface_m: g.bed_surface_m,
            }),
            stress: w.get_resource::<StressSums>().cloned(),
            tables: self.save_tables(),
            wall_s,
            lineage: lineage.clone(),
            random_generators: "none: no random generator is drawn from after the initial state".into(),
            decomposition: None,
        };
        Checkpoint { manifest, store, pairs: pairs.parts().clone(), gas }
    }

    /// The stress sums of a checkpoint, in place of this run's (after
    /// [`Simulation::enable_stress_profile`]).
    pub fn load_stress(&mut self, st: Option<&StressSums>) -> Result<(), String> {
        match (st, self.world.contains_resource::<StressSums>()) {
            (Some(st), true) => {
                self.world.insert_resource(st.clone());
                Ok(())
            }
            (None, false) => Ok(()),
            (Some(_), false) => Err("the checkpoint measured the stress profile and this run does not".into()),
            (None, true) => Err("this run measures the stress profile and the checkpoint did not".into()),
        }
    }

    /// Measures the shear-stress profile from now on (`systems::stress`: the
    /// `StressSums` resource, planes at the profiles table's bin centres, and
    /// its system every gas step). `run_scene` turns it on for the profiles
    /// table; a run without that table (a benchmark) does not pay for it.
    pub fn enable_stress_profile(&mut self, s: &Scenario) {
        if self.world.contains_resource::<StressSums>() {
            return;
        }
        let planes = (s.domain.height_m / s.output.profile_bin_m).ceil() as usize;
        self.world.insert_resource(StressSums::new(s.output.profile_bin_m, planes));
        self.add_plugin(&sys::StressProfile);
    }

    /// Adds a feature's systems to the step (see [`plugins`] for the scene's own).
    pub fn add_plugin(&mut self, plugin: &dyn sys::Plugin) {
        let substep = self.world.remove_resource::<sys::SubstepSchedule>().expect("the run has its particle step");
        let mut s =
            sys::Schedules { step: std::mem::replace(&mut self.step, Schedule::new(sys::Step)), substep: substep.0 };
        plugin.build(&mut s);
        self.step = s.step;
        self.world.insert_resource(sys::SubstepSchedule(s.substep));
    }

    /// The particle-step schedule, to add systems to its sets (`systems::SubstepSet`).
    pub fn substep_mut(&mut self) -> &mut Schedule {
        &mut self.world.resource_mut::<sys::SubstepSchedule>().into_inner().0
    }

    /// One gas step: the gas solve, `substeps` particle steps, then write-back, measure, probes, output.
    pub fn step(&mut self) {
        self.advance(1);
    }

    /// `n` gas steps. Entering the thread pool costs tens of microseconds (a
    /// hand-over to a worker thread), so it is entered once for all of them.
    ///
    /// Stops at the first particle step that makes any grain's position,
    /// velocity or spin non-finite, and takes no step after that: see
    /// [`Simulation::health`], or use [`Simulation::try_advance`], which says so.
    pub fn advance(&mut self, n: u64) {
        let _ = self.try_advance(n);
    }

    /// `n` gas steps, like [`Simulation::advance`]; returns the failure when a
    /// particle step made the state non-finite (that step is completed, the
    /// rest of its gas step is not: no gas solve, probe or sample sees the
    /// bad state). Once failed, it takes no more steps and returns the same failure.
    pub fn try_advance(&mut self, n: u64) -> Result<(), sys::check::NonFinite> {
        let substeps = self.world.resource::<TimeSteps>().substeps_per_gas_step;
        let Simulation { world, step: gas_step, pool, solo, pool_choice, .. } = self;
        // With a one-thread pool beside it, the chooser picks the pool for this call.
        let all = match pool_choice {
            PoolChoice::Chooser => solo.as_ref().is_none_or(|(_, chooser)| chooser.use_all()),
            PoolChoice::All => true,
            PoolChoice::One => solo.is_none(),
        };
        // Timed only for the chooser (a one-thread run, or a pool set from
        // outside, has no use for the figures).
        let chooser = solo.is_some() && *pool_choice == PoolChoice::Chooser;
        let run_on = match solo {
            Some((one, _)) if !all => &*one,
            _ => &*pool,
        };
        let (t0, cpu0) = (std::time::Instant::now(), chooser.then(process_cpu_s).flatten());
        let result = run_on.install(|| {
            let failed = |world: &World| world.resource::<sys::check::Health>().failure.clone();
            // State put into the store from outside since the last call: found before any system sees it.
            let step = world.resource::<Clock>().step;
            let dt = world.resource::<TimeSteps>().particle_step_s;
            world.resource_scope(|world, mut health: Mut<sys::check::Health>| {
                let store = world.resource::<GrainStore>();
                if let Some(k) = sys::check::scan(store) {
                    sys::check::record(&mut health, store, k, step, dt);
                }
            });
            if let Some(f) = failed(world) {
                return Err(f);
            }
            // The time between calls is no phase's.
            world.insert_resource(sys::PhaseClock(std::time::Instant::now()));
            sys::par::with_workers_awake(|| {
                for _ in 0..n {
                    gas_step.run(world);
                    if let Some(f) = failed(world) {
                        return Err(f);
                    }
                }
                Ok(())
            })
        });
        // Only the chooser's own picks feed its averages: a pool set from
        // outside (a benchmark's) would leave it with figures it did not choose.
        if let (Some((_, c)), true) = (solo, chooser) {
            let cpu = cpu0.and_then(|a| Some(process_cpu_s()? - a));
            c.record(all, t0.elapsed().as_secs_f64(), n * substeps as u64, cpu);
        }
        result
    }

    /// Which pool the next calls run on: all the simulation's threads, one,
    /// or the thread chooser's pick ([`ThreadChooser`], the default). The
    /// numbers are the same on either; benchmarks set it to compare the two
    /// in the same process and the same minutes.
    pub fn set_pool_choice(&mut self, choice: PoolChoice) {
        self.pool_choice = choice;
    }

    /// The thread chooser's calls so far: on all threads, and in all (None
    /// with one thread, or while the pool is set from outside).
    pub fn chooser_calls(&self) -> Option<(u64, u64)> {
        let (_, c) = self.solo.as_ref()?;
        (self.pool_choice == PoolChoice::Chooser).then_some((c.calls_on_all, c.calls))
    }

    /// The first non-finite value the run met, if any (the run stopped there).
    pub fn health(&self) -> Option<&sys::check::NonFinite> {
        self.world.resource::<sys::check::Health>().failure.as_ref()
    }

    /// The run's time steps (particle step, substeps, gas step).
    pub fn time_steps(&self) -> TimeSteps {
        *self.world.resource::<TimeSteps>()
    }

    /// Simulated time [s].
    pub fn time_s(&self) -> f64 {
        self.world.resource::<Clock>().time_s
    }

    /// Particle steps taken.
    pub fn steps(&self) -> u64 {
        self.world.resource::<Clock>().step
    }

    /// Writes the store back to the components and returns every grain's state, by id.
    pub fn snapshot(&mut self) -> Vec<GrainState> {
        let Simulation { world, writeback, pool, .. } = self;
        pool.install(|| writeback.run(world));
        let mut q = self.world.query::<(&GrainId, &Position, &Velocity, &Spin, &GrainProps, Has<Fixed>)>();
        let mut out: Vec<GrainState> = q
            .iter(&self.world)
            .map(|(id, p, v, s, props, fixed)| GrainState {
                id: id.0,
                pos: p.0,
                vel: v.0,
                omega: s.0,
                diameter_m: props.diameter_m,
                fixed,
            })
            .collect();
        out.sort_by_key(|g| g.id);
        out
    }

    /// The names of every scheduled system in the order they run: the gas
    /// solve, the particle step (run `substeps` times in its place) and the
    /// rest of the gas step; then each table's probe, which the probe set runs.
    pub fn scheduled_systems(&mut self) -> Vec<String> {
        self.step.initialize(&mut self.world).expect("the step schedule builds");
        let substep = self.world.resource_scope(|world, mut sub: Mut<sys::SubstepSchedule>| {
            sub.0.initialize(world).expect("the particle-step schedule builds");
            sys::system_names(&sub.0)
        });
        let mut names = Vec::new();
        for n in sys::system_names(&self.step) {
            if n.ends_with("run_substeps") {
                names.extend(substep.iter().cloned());
            } else if !n.ends_with("run_probes") {
                names.push(n);
            }
        }
        names.extend(self.probe_systems().into_iter().map(|(_, n)| n));
        names
    }

    /// Total kinetic energy, translational and rotational [J].
    pub fn kinetic_energy_j(&self) -> f64 {
        kinetic_energy(self.world.resource::<GrainStore>())
    }
}

/// Spawns one entity per store entry (in store order) with the grain's
/// components, and records the entities in the store.
fn spawn_entities(world: &mut World, store: &mut GrainStore, density_kg_m3: f64) {
    for k in 0..store.len() {
        spawn_grain(world, store, k, density_kg_m3);
    }
}

/// Spawns the entity of store grain `k` with its components, and notes it in the store.
pub(crate) fn spawn_grain(world: &mut World, store: &mut GrainStore, k: usize, density_kg_m3: f64) {
    let props = GrainProps::sphere(density_kg_m3, 2.0 * store.radius[k]);
    let mut e = world.spawn((
        GrainId(store.id[k]),
        Position(store.pos[k]),
        Velocity(store.vel[k]),
        Spin(store.omega[k]),
        Contact { count: store.contacts[k], on_wall: store.wall_shear[k] != 0.0, force_n: store.force[k] },
        props,
    ));
    if store.is_fixed(k) {
        e.insert(Fixed);
    }
    store.entity[k] = e.id();
}

/// The gas of a gridded model at the start: the log law above the bed
/// ([`gas_field`]), with the void fraction of the grains, so that the first
/// step sees no d(alpha)/dt from nothing.
fn initial_gas(scene: &LoadedScenario, store: &GrainStore, bed_y_m: f64, ranks: Option<&RankSums>) -> GasField {
    let s = &scene.scenario;
    let mut field = gas_field(scene, bed_y_m);
    let mut cells = vec![0u32; store.len()];
    sys::fluid::void_fraction_over(store, &mut field, s.grains.diameter_m, &mut cells, ranks);
    if !field.alpha_prev.is_empty() {
        field.alpha_prev.clone_from(&field.alpha);
    }
    field
}

/// The gas model of the scene a checkpoint was written under.
fn ck_model(ck: &crate::checkpoint::Checkpoint) -> Option<GasModel> {
    crate::checkpoint::scene_of(ck).ok().map(|s| s.physics.gas)
}

/// Gas parameters of a scene with a gas model.
pub fn gas_params(scene: &LoadedScenario) -> GasParams {
    let s = &scene.scenario;
    GasParams {
        model: s.physics.gas,
        rho_kg_m3: s.gas.density_kg_m3,
        mu_pa_s: s.gas.viscosity_pa_s,
        tau_top_pa: s.gas.top_shear_stress_pa,
        u_star_m_s: (s.gas.top_shear_stress_pa / s.gas.density_kg_m3).sqrt(),
        y0_m: crate::scenario::roughness_length(s),
        magnus: s.physics.magnus,
        fluid_torque: s.physics.fluid_torque,
        depth_m: s.grains.diameter_m,
        grain_diameter_m: s.grains.diameter_m,
        solver: s.gas.solver,
        turbulence_origin: crate::scenario::turbulence_origin(s),
        solve_beside_particles: s.gas.solve_beside_particles,
    }
}

/// The initial gas field: the log profile `(u*/kappa) ln(z/y0)` at every cell
/// centre (Sec. 3), with `z = y - bed_y_m` the height above the bed surface
/// (still air inside the bed: a log law from the wall would blow 40 m/s
/// through the packed bed and drag it along, an entrainment the paper excludes).
pub fn gas_field(scene: &LoadedScenario, bed_y_m: f64) -> GasField {
    let s = &scene.scenario;
    let g = gas_params(scene);
    let nx = if s.physics.gas == GasModel::Column { 1 } else { s.gas.nx as usize };
    let ny = s.gas.ny as usize;
    let dy = s.domain.height_m / ny as f64;
    let n = nx * ny;
    let mut u = vec![0.0; n];
    for j in 0..ny {
        let (uj, _) = sys::fluid::log_wind(&g, (j as f64 + 0.5) * dy - bed_y_m);
        u[j * nx..(j + 1) * nx].iter_mut().for_each(|x| *x = uj);
    }
    let simplec = s.physics.gas == GasModel::SimplecKEpsilon;
    let m = if simplec { n } else { 0 }; // arrays only the 2D model uses
    let mut f = GasField {
        nx,
        ny,
        dx_m: s.domain.width_m / nx as f64,
        dy_m: dy,
        u_east: if simplec { u.clone() } else { Vec::new() },
        u,
        v: vec![0.0; n],
        p: vec![0.0; m],
        k: vec![0.0; m],
        eps: vec![0.0; m],
        v_north: vec![0.0; if simplec { n + nx } else { 0 }],
        alpha_prev: vec![1.0; m],
        mu_t: vec![0.0; n],
        alpha: vec![1.0; n],
        drag_coef: vec![0.0; n],
        drag_coef_up: vec![DVec2::ZERO; n],
        magnus_reaction: vec![DVec2::ZERO; n],
        bed_surface_m: 0.0,
    };
    if simplec {
        sys::gas_simplec::initial_turbulence(&mut f, s.gas.turbulence_intensity, g.rho_kg_m3);
    }
    f
}

/// Total kinetic energy of the store, translational and rotational [J].
pub fn kinetic_energy(s: &GrainStore) -> f64 {
    kinetic_energy_of(s, 0..s.len())
}

/// [`kinetic_energy`] of the entries `grains` [J].
pub fn kinetic_energy_of(s: &GrainStore, grains: impl Iterator<Item = usize>) -> f64 {
    let mut e = 0.0;
    for k in grains {
        let m = s.mass[k];
        let r = s.radius[k];
        e += 0.5 * m * s.vel[k].length_squared() + 0.5 * (0.4 * m * r * r) * s.omega[k] * s.omega[k];
    }
    e
}

/// CPU time this process has used, all its threads [s] (`None` where the
/// clock is not available); to the microsecond, unlike `/proc`'s ticks.
#[cfg(unix)]
fn process_cpu_s() -> Option<f64> {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec it is given and nothing else.
    let ok = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) } == 0;
    ok.then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

/// Not read outside Unix: the chooser goes by timing alone there.
#[cfg(not(unix))]
fn process_cpu_s() -> Option<f64> {
    None
}

/// Which pool a simulation with more than one thread steps on ([`Simulation::set_pool_choice`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PoolChoice {
    /// The [`ThreadChooser`]'s pick, call by call.
    #[default]
    Chooser,
    /// Always all threads.
    All,
    /// Always one thread.
    One,
}

/// Runs the steps on all threads or on one, whichever the calls found
/// faster: on a machine with fewer free cores than threads the threads wait
/// for each other (a worker that lost its core holds its share of a phase
/// for a whole time slice), and one thread is faster. The numbers are the
/// same either way (fixed chunks, fixed summation order).
///
/// The choice changes only through a try: one call on the other pool,
/// taken over when it beats the current pool's average, and kept when the
/// call after it does too (a call can win by chance). A try comes every
/// [`ThreadChooser::TRY_EVERY`] calls while the tries that lost have cost
/// at most [`ThreadChooser::TRY_BUDGET`] of the run's time, and sooner,
/// within [`ThreadChooser::SIGNAL_BUDGET`], when the current pool's calls
/// say the load changed: a call much slower than its average, or an average
/// above the other pool's. So the choice follows the machine's load, and on
/// a busy machine, where calls swing by 2x, the tries cost at most a few
/// percent over always taking the better pool (a try that lost, or a
/// chance win, costs what its call took beyond the current pool's average).
///
/// Timing alone cannot see one case: two runs of two threads each on two
/// cores (a sweep's `--jobs 2 --threads 2`). Each run's one-thread try then
/// competes with the other's two threads and looks no faster, so both stay
/// on two threads, 5-9% slower than both on one. So the chooser also reads
/// how many CPUs the process got during its calls on all threads: under
/// [`ThreadChooser::STARVED_CPUS`] in two such calls in a row the threads
/// cannot beat one thread by much, and it goes to one thread. It tries all
/// threads again on a schedule only, each try that finds them starved
/// again losing at least the time its threads waited for a core.
/// Made by [`ThreadChooser::new`] (the default knows no thread count).
#[derive(Debug, Default)]
pub struct ThreadChooser {
    /// Moving averages of the wall time per particle step [s], all threads and one.
    all_s: Option<f64>,
    one_s: Option<f64>,
    /// The pool the calls run on between tries: all threads (the first call's) or one.
    on_one: bool,
    /// Calls made, those on all threads, and calls since the last try.
    calls: u64,
    calls_on_all: u64,
    since_try: u64,
    /// The current pool's last call said the load changed: try the other one next.
    signal: bool,
    /// The last call was a try that won: the average per step [s] of the
    /// pool it took over from, which the next call must beat too, or the
    /// choice goes back (a call can win by chance when calls swing).
    probation: Option<f64>,
    /// Wall time of every call [s], what the tries that lost cost beyond
    /// the current pool's average for the same steps [s], and what the tries
    /// that found all threads starved cost (kept apart: so that the tries of
    /// one thread on a quiet machine do not hold back the way back from a
    /// moment that only looked starved) [s].
    spent_s: f64,
    lost_s: f64,
    starved_lost_s: f64,
    /// The last calls on all threads in a row that got fewer than
    /// [`ThreadChooser::STARVED_CPUS`] (CPU time over wall time).
    starved_calls: u32,
    /// Threads of the pool of all threads.
    threads: f64,
}

impl ThreadChooser {
    /// The chooser of a pool of `threads` threads (beside the one-thread pool).
    pub fn new(threads: usize) -> ThreadChooser {
        ThreadChooser { threads: threads as f64, ..ThreadChooser::default() }
    }

    /// Fewest calls between two scheduled tries.
    pub const TRY_EVERY: u64 = 64;
    /// Scheduled tries stop while the tries that lost cost more than this share of the run's time.
    pub const TRY_BUDGET: f64 = 0.005;
    /// Tries on a sign of a load change stop while the tries that lost cost more than this share.
    pub const SIGNAL_BUDGET: f64 = 0.02;
    /// Fewer CPUs than this during the calls on all threads: starved (see above).
    pub const STARVED_CPUS: f64 = 1.5;

    /// Whether the calls on all threads got too few CPUs to beat one thread.
    fn starved(&self) -> bool {
        self.starved_calls >= 2 // one call under the bar is a moment's load; two are not
    }

    /// The choice for the next call: all threads (true) or one.
    fn use_all(&self) -> bool {
        !self.on_one ^ self.tries_next()
    }

    /// Whether the next call is a try of the pool not current.
    fn tries_next(&self) -> bool {
        match self.calls {
            0 | 1 => return false, // warms up, then measures all threads
            2 => return true,      // measures one
            _ => {}
        }
        let within = |share: f64| self.lost_s <= share * self.spent_s;
        // Starved, the timings are no sign: all threads' tries slow whatever
        // took their cores more than themselves, and that in turn makes one
        // thread's calls swing. Scheduled tries come 4x as often instead (a
        // starved one costs at least a quarter of its call, so the budget
        // spaces them as before; one that finds the cores free costs nothing).
        if self.on_one && self.starved() {
            return self.since_try >= Self::TRY_EVERY / 4 && self.starved_lost_s <= Self::TRY_BUDGET * self.spent_s;
        }
        (self.signal && within(Self::SIGNAL_BUDGET)) || (self.since_try >= Self::TRY_EVERY && within(Self::TRY_BUDGET))
    }

    /// The call just made: on all threads (`all`) or one, `steps` particle
    /// steps in `call_s` seconds of wall time, and the process's CPU time
    /// during it [s] (`None`: not known).
    fn record(&mut self, all: bool, call_s: f64, steps: u64, cpu_s: Option<f64>) {
        if steps == 0 {
            return; // no step: the call's time says nothing of the pool
        }
        if self.calls == 0 {
            // The run's first call pays its first touches of memory and its
            // threads' start (on the peer's agitated bed 2.1x the next calls'
            // time, and 1.5 CPUs of two): no measure of all threads. One
            // thread beat it in one run in three, which then stayed on one
            // thread for 64 calls.
            (self.calls, self.calls_on_all, self.spent_s) = (1, all as u64, call_s);
            return;
        }
        // CPUs the process got during a call on all threads.
        let got = cpu_s.filter(|_| all).map(|cpu| cpu / call_s.max(1e-9));
        if let Some(got) = got {
            self.starved_calls = if got < Self::STARVED_CPUS { self.starved_calls.saturating_add(1) } else { 0 };
        }
        let per_step = call_s / steps as f64;
        let tried = all == self.on_one;
        let current = if self.on_one { self.one_s } else { self.all_s };
        let slot = if all { &mut self.all_s } else { &mut self.one_s };
        // A call much slower than the average of its pool: the load changed.
        let surprise = !tried && slot.is_some_and(|m| per_step > 1.3 * m);
        // Weighted towards the latest call: the load of the machine changes.
        let own = slot.map_or(per_step, |m| 0.5 * m + 0.5 * per_step);
        *slot = Some(own);
        self.spent_s += call_s;
        self.calls += 1;
        self.calls_on_all += all as u64;
        self.since_try += 1;
        self.signal = false;
        if all && self.starved() {
            // All threads did not get their CPUs: one thread from now on. A
            // try of them that found them starved again costs what it took
            // beyond one thread's average, and at least the share of its
            // threads' time they waited for a core, which it took from
            // whatever else runs here (often no slower itself: a sweep's
            // other job, on two threads, made one thread look slow).
            if tried {
                let waited = call_s * (1.0 - got.unwrap_or(0.0) / self.threads).max(0.0);
                let beyond = current.map_or(0.0, |m| call_s - m * steps as f64);
                self.starved_lost_s += beyond.max(waited);
                self.since_try = 0;
            }
            self.on_one = true;
            self.probation = None;
        } else if tried {
            self.since_try = 0;
            match current {
                Some(m) if per_step >= m => self.lost_s += call_s - m * steps as f64,
                // The other pool beat the current one's average: it becomes current.
                _ => {
                    self.on_one = !all;
                    self.probation = current;
                }
            }
        } else if let Some(m) = self.probation.take().filter(|&m| per_step > m) {
            // The win was chance: back to the pool before, and this call counts as the try's loss.
            self.lost_s += call_s - m * steps as f64;
            self.on_one = all;
        } else {
            let other = if all { self.one_s } else { self.all_s };
            self.signal = surprise || other.is_some_and(|o| o < own);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Steps `calls` calls of the chooser on wall times `time(call, all)`
    /// [s per call of one step]; returns the calls' choices (true: all
    /// threads) and their total time.
    fn chooser_run(calls: usize, mut time: impl FnMut(usize, bool) -> f64) -> (Vec<bool>, f64) {
        let mut c = ThreadChooser::new(2);
        let (mut on_all, mut total) = (Vec::new(), 0.0);
        for k in 0..calls {
            let all = c.use_all();
            let t = time(k, all);
            c.record(all, t, 1, None);
            on_all.push(all);
            total += t;
        }
        (on_all, total)
    }

    /// The chooser follows the faster pool: all threads while the machine
    /// is quiet, one when it is loaded (calls 200-599), all again after; it
    /// switches within three calls of each change, and the tries of the
    /// slower pool cost at most its budgets.
    #[test]
    fn thread_chooser_takes_the_faster_pool_and_follows_the_load() {
        let loaded = |k: usize| (200..600).contains(&k);
        let time = |k: usize, all: bool| if all == loaded(k) { 2.0 } else { 1.0 };
        let (on_all, total) = chooser_run(3000, time);
        for (change, all_after) in [(200, false), (600, true)] {
            let switched = on_all[change..].iter().position(|&a| a == all_after).unwrap();
            assert!(switched <= 3, "switched {switched} calls after call {change}");
        }
        // Every call at 1 s on the faster pool would take 3000 s.
        let budget = ThreadChooser::TRY_BUDGET + ThreadChooser::SIGNAL_BUDGET;
        assert!(total <= 3000.0 * (1.0 + budget) + 2.0 * 3.0, "{total} s against 3000 s");
        let tries = on_all[210..600].iter().filter(|&&a| a).count() + on_all[610..].iter().filter(|&&a| !a).count();
        assert!(tries <= (3000.0 * ThreadChooser::TRY_BUDGET) as usize + 1, "{tries} calls on the slower pool");
    }

    /// On a busy machine calls swing by 2x or more, and the averages of the
    /// two pools cross by chance: the chooser still costs at most its
    /// budgets over always taking the pool that is faster on average, be it
    /// one thread (a loaded machine) or all (a quiet one).
    #[test]
    fn thread_chooser_tries_cost_at_most_their_budget_when_calls_are_noisy() {
        let mut rng = crate::init::Rng::new(7);
        let mut uniform = move || rng.uniform();
        let budget = ThreadChooser::TRY_BUDGET + ThreadChooser::SIGNAL_BUDGET;
        // (all threads, one thread): the lowest time and the spread of a call [s].
        for (all, one, all_faster) in [((1.0, 2.0), (0.8, 0.8), false), ((0.6, 0.3), (1.0, 0.3), true)] {
            let calls = 20_000;
            let mut best = 0.0;
            let (_, total) = chooser_run(calls, |_, on_all| {
                let (ta, to) = (all.0 + all.1 * uniform(), one.0 + one.1 * uniform());
                best += if all_faster { ta } else { to };
                if on_all { ta } else { to }
            });
            assert!(
                total <= best * (1.0 + budget) + 3.0,
                "{total} s against {best} s on the faster pool (all threads faster: {all_faster})"
            );
        }
    }

    /// Two runs of two threads each on two cores (a sweep's `--jobs 2
    /// --threads 2`), the second started 100 calls after the first, calls
    /// side by side. Alone, the first takes 0.6 s a call on both threads
    /// (two CPUs), 1.0 s on one. Together: both on all threads, each gets
    /// one CPU and takes 1.1 s; one on one thread beside the other's two,
    /// it gets two thirds of a core (1.5 s), the other 1.33 CPUs (0.95 s);
    /// both on one, 1.0 s each. Timing alone keeps both on all threads (a
    /// try of one thread looks slower); with the CPUs they got, both go to
    /// one thread and stay there.
    #[test]
    fn thread_choosers_of_two_runs_on_two_cores_both_go_to_one_thread() {
        let together = |a: bool, b: bool| match (a, b) {
            (true, true) => ((1.1, 1.0), (1.1, 1.0)),
            (false, true) => ((1.5, 0.67), (0.95, 1.33)),
            (true, false) => ((0.95, 1.33), (1.5, 0.67)),
            (false, false) => ((1.0, 1.0), (1.0, 1.0)),
        };
        for with_cpus in [true, false] {
            let (mut a, mut b) = (ThreadChooser::new(2), ThreadChooser::new(2));
            let (mut both_one, mut total_a) = (0, 0.0);
            let cpu = |t: f64, c: f64| with_cpus.then_some(t * c);
            for k in 0..2100 {
                let ua = a.use_all();
                if k < 100 {
                    let (t, c) = if ua { (0.6, 2.0) } else { (1.0, 1.0) };
                    a.record(ua, t, 1, cpu(t, c));
                    continue;
                }
                let ub = b.use_all();
                let ((ta, ca), (tb, cb)) = together(ua, ub);
                a.record(ua, ta, 1, cpu(ta, ca));
                b.record(ub, tb, 1, cpu(tb, cb));
                both_one += (k >= 120 && !ua && !ub) as usize;
                total_a += ta;
            }
            if with_cpus {
                // Each tries all threads on the schedule, and finds them starved again.
                let tries = 2 * 2000 / ThreadChooser::TRY_EVERY as usize + 2;
                assert!(both_one >= 1980 - tries, "both on one thread in {both_one} of 1980 calls");
                assert!(total_a <= 2000.0 * 1.03, "{total_a} s against 2000 s");
            } else {
                assert!(both_one < 100, "timing alone: both on one thread in {both_one} of 1980 calls");
            }
        }
    }

    /// On a quiet machine a call now and then gets one CPU instead of two
    /// (a moment's load): the chooser stays on all threads, and after two
    /// such calls in a row it is back on them at the next scheduled try.
    #[test]
    fn thread_chooser_stays_on_all_threads_through_a_starved_call_now_and_then() {
        let mut c = ThreadChooser::new(2);
        let mut on_all = 0;
        for k in 0..3000 {
            let all = c.use_all();
            let blip = k % 50 == 25 || matches!(k % 1000, 600 | 601); // and once every 1000 calls, two in a row
            let (t, cpus) = if all { (if blip { 1.2 } else { 1.0 }, if blip { 1.0 } else { 2.0 }) } else { (1.6, 1.0) };
            c.record(all, t, 1, Some(t * cpus));
            on_all += all as usize;
        }
        // Three times back within a quarter of the schedule, and the scheduled tries of one thread.
        let off = 3 * (ThreadChooser::TRY_EVERY as usize / 4 + 2) + 3000 / ThreadChooser::TRY_EVERY as usize + 2;
        assert!(on_all >= 3000 - off, "{on_all} of 3000 calls on all threads");
    }
}
