//! One step of a run, top to bottom.
//!
//! The `Step` schedule is one gas step:
//!
//! 1. `Gas`: the gas solve and the coupling forces it freezes for the step,
//!    in `GasSet` order `Surface -> Prepare -> Lift -> Solve -> Finish -> Torque`
//!    (empty without a gridded gas);
//! 2. `Particles`: one exclusive system, [`run_substeps`], runs the
//!    `Substep` schedule `substeps_per_gas_step` times (one particle step each,
//!    `Drift -> Exchange -> Bin -> Contacts -> Walls -> WallKind ->
//!    FluidForces -> Kick -> Agree`; `Exchange` and `Agree` only under MPI)
//!    and stops at the first particle step that leaves a non-finite state.
//!    When no feature runs between the contact forces and the kick (no rough
//!    wall, no log-profile wind, nothing a user added there), the pair
//!    forces' sums, the wall and the second half kick are one pass in
//!    `Contacts` ([`Dem`], [`Core`]: the same numbers, one meeting of the
//!    threads fewer; their time is booked to contacts);
//! 3. `Writeback -> Measure -> Accumulate -> Probe -> Output`: components,
//!    the bed surface, the stress sums, the probes and the sample clock,
//!    skipped after a failure.
//!
//! Features are [`Plugin`]s: each adds its systems into these named sets and
//! never orders itself against another feature; a feature the scene does not
//! use is not added, and adds nothing. Wall time is booked per phase by lap
//! systems between the sets (the phase of each set is named where the sets
//! are chained, in [`schedules`]), not by the systems themselves.
//! Every schedule runs on a single-threaded executor: the parallelism is
//! inside the kernels (rayon), and a fixed system order keeps runs reproducible.

use bevy_ecs::prelude::*;
use bevy_ecs::schedule::{InternedSystemSet, ScheduleLabel, SingleThreadedExecutor};
use saltecs_components::scenario::GasModel;
use saltecs_components::{GasField, GasParams, Phase, PhaseTimes, TimeSteps};

use crate::dem::check::Health;
use crate::dem::{contact, integrate, neighbour};
use crate::gas::{column as gas_column, fluid, simplec as gas_simplec};
use crate::sample::{measure, stress, writeback};

/// Label of the gas-step schedule: one gas step of the run.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct Step;

/// Label of the particle-step schedule (run by [`run_substeps`]).
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct Substep;

/// Phases of one gas step, chained in this order.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StepSet {
    /// The gas solve and the forces it freezes (see [`GasSet`]).
    Gas,
    /// The particle steps ([`run_substeps`]).
    Particles,
    /// Store -> ECS components, when a sample is due.
    Writeback,
    /// Measurements the probes share (the bed surface), when a sample is due.
    Measure,
    /// Sums kept every gas step (the stress profile).
    Accumulate,
    /// Probes sample the run.
    Probe,
    /// Output sinks and the sample clock.
    Output,
}

/// Parts of the gas solve, chained in this order inside [`StepSet::Gas`].
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GasSet {
    /// The bed surface the turbulence closure starts from.
    Surface,
    /// Void fraction and drag linearisation from the grains.
    Prepare,
    /// Lift forces that join the gas's momentum sources (Magnus).
    Lift,
    /// The gas equations.
    Solve,
    /// The fluid forces on the grains, frozen for the gas step.
    Finish,
    /// The fluid torque on the grains.
    Torque,
}

/// Phases of one particle step, chained in this order.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SubstepSet {
    /// First half kick, drift, periodic wrap, reflective top.
    Drift,
    /// Grains split over MPI ranks: ghosts refreshed, or when a build is
    /// due, grains moved to their new ranks, the ghosts chosen anew and the
    /// pair list built (empty otherwise).
    Exchange,
    /// Neighbour binning and pair-list rebuild.
    Bin,
    /// Grain-grain contact forces.
    Contacts,
    /// Bottom-wall contacts.
    Walls,
    /// What a wall kind does beyond its contacts (the rough wall holds the grains that touch it).
    WallKind,
    /// Drag, Magnus and fluid torque computed per particle step (the log
    /// profile's system; a gridded gas's frozen forces are added in `Kick`).
    FluidForces,
    /// Second half kick (with a gridded gas's frozen fluid forces) and clock.
    Kick,
    /// Grains split over MPI ranks: the ranks agree whether any state went
    /// non-finite, so that all stop at the same step (empty otherwise).
    Agree,
}

/// The two schedules a run is built from; plugins add systems to them.
pub struct Schedules {
    pub step: Schedule,
    pub substep: Schedule,
}

/// A feature of a scene: adds its systems into the named sets of the
/// schedules, and nothing else (no ordering against other features).
pub trait Plugin {
    fn build(&self, s: &mut Schedules);
}

/// The particle-step schedule, held as a resource so that [`run_substeps`]
/// runs it without a schedule-map lookup per particle step.
#[derive(Resource)]
pub struct SubstepSchedule(pub Schedule);

/// True while the state is finite (the rest of a gas step is skipped after a failure).
pub fn healthy(health: Res<Health>) -> bool {
    health.failure.is_none()
}

/// True outside the set-up pass.
fn stepping(setup: Option<Res<SetupPass>>) -> bool {
    setup.is_none()
}

/// Present while the set-up pass runs: the force sets of one particle step
/// without its drift and kick, so that the first half kick uses the forces at t = 0.
#[derive(Resource)]
pub struct SetupPass;

/// The moment the last lap ended, for the phase laps.
#[derive(Resource, Clone, Copy, Debug)]
pub struct PhaseClock(pub std::time::Instant);

/// A system that books the time since the last lap to `phase`.
fn lap(phase: Phase) -> impl FnMut(ResMut<PhaseTimes>, ResMut<PhaseClock>) {
    move |mut times: ResMut<PhaseTimes>, mut clock: ResMut<PhaseClock>| book_lap(&mut times, &mut clock, phase)
}

/// Books the time since the last lap to `phase` and starts the next lap.
fn book_lap(times: &mut PhaseTimes, clock: &mut PhaseClock, phase: Phase) {
    let now = std::time::Instant::now();
    times.seconds[phase as usize] += now.duration_since(clock.0).as_secs_f64();
    clock.0 = now;
}

/// System of `StepSet::Particles`: the particle steps of one gas step,
/// stopping at the first that leaves a non-finite state. With
/// `gas.solve_beside_particles` it also solves the gridded gas, on the
/// pool's other thread while the particle steps run (rayon's `join`: the
/// two halves take whichever thread is free, so the gas's and the steps'
/// own parallel loops fill both cores). The steps use the fluid forces that
/// `GasSet::Finish` froze from the gas of the step before, so the two
/// share no data: the result is the same on any number of threads.
pub fn run_substeps(world: &mut World, mut beside: Local<Option<GasBeside>>) {
    let n = world.resource::<TimeSteps>().substeps_per_gas_step;
    let lagged =
        world.get_resource::<GasParams>().filter(|g| g.solve_beside_particles && g.model.is_gridded()).cloned();
    let gas = lagged.and_then(|g| Some((g, world.remove_resource::<GasField>()?)));
    let dt_gas = world.resource::<TimeSteps>().gas_step_s();
    world.resource_scope(|world, mut substep: Mut<SubstepSchedule>| {
        fit_core(&mut substep.0, world).unwrap_or_else(|e| panic!("{e}"));
        let mut particles = |world: &mut World| {
            for k in 0..n {
                if let Some(mut ahead) = world.get_resource_mut::<integrate::DriftAhead>() {
                    ahead.another_follows = k + 1 < n;
                }
                substep.0.run(world);
                if world.resource::<Health>().failure.is_some() {
                    return;
                }
            }
        };
        match gas {
            Some((g, mut field)) => {
                let solver = beside.get_or_insert_with(GasBeside::default);
                rayon::join(|| solver.step(&g, &mut field, dt_gas), || particles(world));
                world.insert_resource(field);
                // The particle steps booked their own laps; what the join
                // waited beyond them is the gas's (else the next set's lap
                // would book it as write-back).
                world.resource_scope(|world, mut clock: Mut<PhaseClock>| {
                    book_lap(&mut world.resource_mut::<PhaseTimes>(), &mut clock, Phase::Gas)
                });
            }
            None => particles(world),
        }
    });
}

/// The work arrays of a gas solved beside the particle steps (see [`run_substeps`]).
#[derive(Default)]
pub struct GasBeside {
    simplec: Option<gas_simplec::SimplecWork>,
}

impl GasBeside {
    /// One gas step of the scene's gridded model (as `GasSet::Solve` would run it).
    fn step(&mut self, g: &GasParams, f: &mut GasField, dt_s: f64) {
        match g.model {
            GasModel::Column => gas_column::column_step(g, f, dt_s),
            GasModel::SimplecKEpsilon => {
                let w = self.simplec.get_or_insert_with(|| gas_simplec::SimplecWork::new(f.nx, f.ny));
                gas_simplec::simplec_step(g, f, w, dt_s);
            }
            GasModel::None | GasModel::LogProfile => unreachable!("only a gridded gas is solved beside the particles"),
        }
    }
}

/// The empty schedules of a run: the sets in their order with a lap after
/// each, and `run_substeps` in `Particles`. Plugins fill them.
pub fn schedules() -> Schedules {
    let mut step = Schedule::new(Step);
    step.set_executor(SingleThreadedExecutor::new());
    step.configure_sets(
        (
            StepSet::Gas,
            StepSet::Particles,
            StepSet::Writeback,
            StepSet::Measure,
            StepSet::Accumulate,
            StepSet::Probe,
            StepSet::Output,
        )
            .chain(),
    );
    // Nothing after the particle steps sees a state that went non-finite.
    step.configure_sets(
        (StepSet::Writeback, StepSet::Measure, StepSet::Accumulate, StepSet::Probe, StepSet::Output).run_if(healthy),
    );
    step.configure_sets(
        (GasSet::Surface, GasSet::Prepare, GasSet::Lift, GasSet::Solve, GasSet::Finish, GasSet::Torque)
            .chain()
            .in_set(StepSet::Gas),
    );
    // Each set's wall time goes to its phase (the particle steps' to theirs, in Substep).
    let gas = [
        (GasSet::Surface.intern(), Phase::Gas),
        (GasSet::Prepare.intern(), Phase::Coupling),
        (GasSet::Lift.intern(), Phase::Coupling),
        (GasSet::Solve.intern(), Phase::Gas),
        (GasSet::Finish.intern(), Phase::Coupling),
        (GasSet::Torque.intern(), Phase::Coupling),
    ];
    add_laps(&mut step, &gas, Some(StepSet::Particles.intern()));
    step.add_systems(run_substeps.in_set(StepSet::Particles));
    let after = [
        (StepSet::Writeback.intern(), Phase::Writeback),
        (StepSet::Measure.intern(), Phase::Probes),
        (StepSet::Accumulate.intern(), Phase::Probes),
        (StepSet::Probe.intern(), Phase::Probes),
        (StepSet::Output.intern(), Phase::Output),
    ];
    add_laps(&mut step, &after, None);

    let mut substep = Schedule::new(Substep);
    substep.set_executor(SingleThreadedExecutor::new());
    use SubstepSet::*;
    substep.configure_sets((Drift, Exchange, Bin, Contacts, Walls, WallKind, FluidForces, Kick, Agree).chain());
    substep.configure_sets((Drift, Kick).run_if(stepping));
    let sets = [
        (Drift.intern(), Phase::Integrate),
        (Exchange.intern(), Phase::Bin),
        (Bin.intern(), Phase::Bin),
        (Contacts.intern(), Phase::Contacts),
        (Walls.intern(), Phase::Walls),
        (WallKind.intern(), Phase::Walls),
        (FluidForces.intern(), Phase::Coupling),
        (Kick.intern(), Phase::Integrate),
        (Agree.intern(), Phase::Integrate),
    ];
    add_laps(&mut substep, &sets, None);
    Schedules { step, substep }
}

/// A lap after each run of `sets` (chained sets, in their order) booked to
/// one phase, and before the next set (or before `then` after the last),
/// booking the run's time to its phase. One lap per run, not per set: each
/// lap is a system the executor runs every particle step, and three of the
/// particle step's nine sets share their phase with the set before.
fn add_laps(schedule: &mut Schedule, sets: &[(InternedSystemSet, Phase)], then: Option<InternedSystemSet>) {
    for (i, &(set, phase)) in sets.iter().enumerate() {
        let following = sets.get(i + 1);
        if following.is_some_and(|n| n.1 == phase) {
            // The next set's lap books this one's time too.
            continue;
        }
        match following.map(|n| n.0).or(then) {
            Some(next) => schedule.add_systems(lap(phase).after(set).before(next)),
            None => schedule.add_systems(lap(phase).after(set)),
        };
    }
}

/// Names of the systems in a schedule, in execution order (the schedule must
/// have been initialised or run), without the phase laps.
pub fn system_names(schedule: &Schedule) -> Vec<String> {
    match schedule.systems() {
        Ok(it) => it.map(|(_, s)| s.name().to_string()).filter(|n| !n.contains("schedule::lap")).collect(),
        Err(_) => Vec::new(),
    }
}

// ---------------------------------------------------------------- plugins

/// The granular core: drift, binning, and one system in `Contacts`
/// ([`integrate::contacts_and_kick`]) for the pair contacts, then the pair
/// forces' sums, the wall and the second half kick as one pass: the same
/// numbers as the four systems, one meeting of the threads a particle step
/// fewer, and no switch of systems between the two passes.
/// [`fit_core`] takes the pass apart as far as the scene's other systems need.
pub struct Dem;
impl Plugin for Dem {
    fn build(&self, s: &mut Schedules) {
        s.substep.add_systems((
            integrate::kick_drift.in_set(SubstepSet::Drift),
            neighbour::rebuild_neighbours.in_set(SubstepSet::Bin),
            integrate::contacts_and_kick.in_set(SubstepSet::Contacts),
        ));
    }
}

/// The form of the core in a run's particle-step schedule (a resource).
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Core {
    /// The pair contacts, the pair forces' sums, the wall and the second
    /// half kick as four systems in their sets (`Contacts`, `Walls`,
    /// `Kick`), so that a feature's systems can run between them
    /// (`WallKind`, `FluidForces`).
    Split,
    /// The four as [`Dem`]'s one system (the pair kernel, then one pass),
    /// their time booked to contacts; with
    /// [`integrate::DriftAhead`] in the world, the pass also does the next
    /// particle step's first half kick and drift (booked to contacts too).
    Fused,
}

/// How many systems the particle-step schedule's graph held when
/// [`fit_core`] last looked at it (a resource): systems are only added, so
/// the same count is the same schedule.
#[derive(Resource, Clone, Copy, Debug, PartialEq, Eq)]
struct CoreFitted {
    systems: usize,
}

/// What a particle-step schedule with the fused core (initialised, so that
/// its sets' systems are known) allows: None when its sets from `Contacts`
/// to `Kick` hold more than the core's systems (the pass must be split);
/// else whether the pass may drift ahead (`Agree` empty and `Drift` only the
/// first half kick and drift).
fn fused_allows(schedule: &Schedule) -> Option<bool> {
    let count = |set: SubstepSet| schedule.graph().systems_in_set(set.intern()).map_or(0, |s| s.len());
    use SubstepSet::*;
    // The fused core's own system.
    let core = [(Contacts, 1), (Walls, 0), (WallKind, 0), (FluidForces, 0), (Kick, 0)];
    core.iter().all(|&(set, n)| count(set) == n).then(|| count(Agree) == 0 && count(Drift) == 1)
}

/// Makes the core of a run's particle-step schedule (built with [`Dem`],
/// fused) no more fused than the schedule's other systems allow: the pass
/// goes back to the four systems when a system runs between the forces
/// and the kick (a rough wall, the log-profile wind, a user's), and stops
/// drifting ahead ([`integrate::DriftAhead`] removed) when one runs between
/// the kick and the next drift (MPI's `Agree`). Never more fused than it
/// was: systems are added to a schedule, not taken away. Run when the run
/// is built and before each gas step's particle steps, so that a system
/// added later (`Simulation::substep_mut`, a later plugin) is seen before
/// the next gas step; when the schedule holds as many systems as at the
/// last fit, nothing was added and the answer stands (the look at the
/// sets took 3-6 us a gas step, time the other threads waited). Fails when
/// the schedule does not build (a cycle in the systems' order).
pub fn fit_core(schedule: &mut Schedule, world: &mut World) -> Result<(), String> {
    if world.get_resource::<Core>() != Some(&Core::Fused) {
        return Ok(());
    }
    schedule.initialize(world).map_err(|e| format!("the particle-step schedule does not build: {e}"))?;
    // Counted, not taken from `initialize`'s answer: a schedule initialised
    // elsewhere since a system was added (to list its systems) says it did
    // not change. The graph's count, which one definition gives whether or
    // not the executor has run since (`Schedule::systems_len` switches to
    // the executor's).
    let systems = schedule.graph().systems.len();
    if world.get_resource::<CoreFitted>().is_some_and(|f| f.systems == systems) {
        return Ok(());
    }
    world.insert_resource(CoreFitted { systems });
    let allows = fused_allows(schedule);
    if allows != Some(true) {
        world.remove_resource::<integrate::DriftAhead>();
    }
    if allows.is_none() {
        use bevy_ecs::schedule::ScheduleCleanupPolicy::RemoveSystemsOnly;
        schedule.remove_systems_in_set(integrate::contacts_and_kick, world, RemoveSystemsOnly).expect("the fused pass");
        schedule.add_systems((
            (contact::pair_contacts, contact::sum_pair_forces).chain().in_set(SubstepSet::Contacts),
            contact::wall_contacts.in_set(SubstepSet::Walls),
            integrate::kick.in_set(SubstepSet::Kick),
        ));
        world.insert_resource(Core::Split);
    }
    Ok(())
}

/// What every run samples with: the write-back and the bed surface at the
/// scene's samples, and the sample clock after the probes.
pub struct SampleInstants;
impl Plugin for SampleInstants {
    fn build(&self, s: &mut Schedules) {
        s.step.add_systems((
            writeback::write_back.in_set(StepSet::Writeback).run_if(writeback::sample_due),
            measure::measure_bed_surface.in_set(StepSet::Measure).run_if(writeback::sample_due),
            // Last in the gas step, after every probe and sink has seen the sample.
            writeback::advance_sample_clock.in_set(StepSet::Output).run_if(writeback::sample_due),
        ));
    }
}

/// A rough bottom wall: every grain that touches it is held from then on.
pub struct RoughWall;
impl Plugin for RoughWall {
    fn build(&self, s: &mut Schedules) {
        s.substep.add_systems(integrate::hold_on_rough_wall.in_set(SubstepSet::WallKind));
    }
}

/// The prescribed log-law wind: its drag (and lift, torque) every particle step.
pub struct LogProfileWind;
impl Plugin for LogProfileWind {
    fn build(&self, s: &mut Schedules) {
        s.substep.add_systems(fluid::log_profile_forces.in_set(SubstepSet::FluidForces));
    }
}

/// The two-way coupling of a gridded gas: void fraction and drag
/// linearisation before the solve, the frozen fluid forces after it.
pub struct Coupling;
impl Plugin for Coupling {
    fn build(&self, s: &mut Schedules) {
        s.step
            .add_systems((fluid::couple_prepare.in_set(GasSet::Prepare), fluid::couple_finish.in_set(GasSet::Finish)));
    }
}

/// The horizontally averaged column gas (mixing length).
pub struct ColumnGas;
impl Plugin for ColumnGas {
    fn build(&self, s: &mut Schedules) {
        s.step.add_systems(gas_column::column_solve.in_set(GasSet::Solve));
    }
}

/// The 2D SIMPLEC k-epsilon gas.
pub struct SimplecGas;
impl Plugin for SimplecGas {
    fn build(&self, s: &mut Schedules) {
        s.step.add_systems(gas_simplec::simplec_solve.in_set(GasSet::Solve));
    }
}

/// The turbulence closure that starts at the measured bed surface, every gas step.
pub struct BedSurfaceClosure;
impl Plugin for BedSurfaceClosure {
    fn build(&self, s: &mut Schedules) {
        s.step.add_systems(measure::follow_bed_surface.in_set(GasSet::Surface));
    }
}

/// The Magnus lift of a gridded gas, a momentum source of the solve.
pub struct Magnus;
impl Plugin for Magnus {
    fn build(&self, s: &mut Schedules) {
        s.step.add_systems(fluid::magnus_prepare.in_set(GasSet::Lift));
    }
}

/// The fluid torque of a gridded gas on the grains.
pub struct FluidTorque;
impl Plugin for FluidTorque {
    fn build(&self, s: &mut Schedules) {
        s.step.add_systems(fluid::fluid_torque_finish.in_set(GasSet::Torque));
    }
}

/// The shear-stress profile's sums (`systems::stress`), every gas step
/// after the bed surface: only runs that write the profiles table pay for it.
pub struct StressProfile;
impl Plugin for StressProfile {
    fn build(&self, s: &mut Schedules) {
        s.step.add_systems(stress::accumulate_stress.in_set(StepSet::Accumulate));
    }
}
