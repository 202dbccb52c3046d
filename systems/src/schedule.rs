//! System sets and the two schedules of a run.
//!
//! One gas step: `GasStep` (the gas solve and the coupling forces it
//! freezes, absent without a gridded gas), then `Substep` (one particle
//! step) `substeps_per_gas_step` times, then `Outer` (write-back, shared
//! measurements, probes, output). A feature adds its systems into these sets and
//! never orders itself against another feature's systems; a feature the scene
//! does not use adds nothing.

use bevy_ecs::prelude::*;
use bevy_ecs::schedule::{ScheduleLabel, SingleThreadedExecutor};

use saltecs_components::scenario::{BottomWall, GasModel, TurbulenceOrigin};

use crate::dem::{contact, integrate, neighbour};
use crate::gas::{column as gas_column, fluid, simplec as gas_simplec};
use crate::sample::{measure, stress, writeback};

/// Label of the particle-step schedule.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct Substep;

/// Label of the gas solve, run before each gas step's particle substeps.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct GasStep;

/// Label of the gas-step schedule, run after its particle substeps.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct Outer;

/// Phases of one particle step, chained in this order.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SubstepSet {
    /// First half kick, drift, periodic wrap, reflective top.
    Drift,
    /// Neighbour binning and pair-list rebuild.
    Bin,
    /// Grain-grain contact forces.
    Contacts,
    /// Bottom-wall contacts, then (rough wall only) holding the grains that touch it.
    Walls,
    /// Drag, Magnus and fluid torque computed per particle step (the log
    /// profile's system; a gridded gas's frozen forces are added in `Kick`).
    FluidForces,
    /// Second half kick (with a gridded gas's frozen fluid forces) and clock.
    Kick,
}

/// Phases of one gas step, chained in this order.
#[derive(SystemSet, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum OuterSet {
    /// Store -> ECS components, when a sample is due.
    Writeback,
    /// Measurements the probes share (the bed surface), when a sample is due.
    Measure,
    /// Probes sample the components.
    Probe,
    /// Output sinks and the sample clock.
    Output,
}

/// The particle-step schedule with the granular core. Single-threaded
/// executor: the parallelism is inside the kernels (rayon), and a fixed
/// system order keeps runs reproducible.
pub fn substep_schedule() -> Schedule {
    let mut s = Schedule::new(Substep);
    s.set_executor(SingleThreadedExecutor::new());
    s.configure_sets(
        (
            SubstepSet::Drift,
            SubstepSet::Bin,
            SubstepSet::Contacts,
            SubstepSet::Walls,
            SubstepSet::FluidForces,
            SubstepSet::Kick,
        )
            .chain(),
    );
    s.add_systems((
        integrate::kick_drift.in_set(SubstepSet::Drift),
        neighbour::rebuild_neighbours.in_set(SubstepSet::Bin),
        (contact::pair_contacts, contact::sum_pair_forces).chain().in_set(SubstepSet::Contacts),
        contact::wall_contacts.in_set(SubstepSet::Walls),
        integrate::kick.in_set(SubstepSet::Kick),
    ));
    s
}

/// The gas-step schedule with the core's write-back; probes and sinks are
/// added by the caller.
pub fn outer_schedule() -> Schedule {
    let mut s = Schedule::new(Outer);
    s.set_executor(SingleThreadedExecutor::new());
    s.configure_sets((OuterSet::Writeback, OuterSet::Measure, OuterSet::Probe, OuterSet::Output).chain());
    s.add_systems((
        writeback::write_back.in_set(OuterSet::Writeback).run_if(writeback::sample_due),
        measure::measure_bed_surface.in_set(OuterSet::Measure).run_if(writeback::sample_due),
        // Last in the gas step, after every probe and sink has seen the sample.
        writeback::advance_sample_clock.in_set(OuterSet::Output).run_if(writeback::sample_due),
    ));
    s
}

/// Adds the stress profile's sums (`systems::stress`) to the gas-step
/// schedule: every gas step, after the bed surface (the crossings need each
/// gas step). Only runs that write the profiles table, or ask for it, pay for it.
pub fn add_stress_profile(outer: &mut Schedule) {
    outer.add_systems(stress::accumulate_stress.in_set(OuterSet::Measure).after(measure::measure_bed_surface));
}

/// Computes the forces of the current state without moving anything (run once
/// before the first step, so that the first half kick uses the forces at t = 0).
pub fn setup_schedule() -> Schedule {
    let mut s = Schedule::new(Substep);
    s.set_executor(SingleThreadedExecutor::new());
    s.add_systems(
        (neighbour::rebuild_neighbours, contact::pair_contacts, contact::sum_pair_forces, contact::wall_contacts)
            .chain(),
    );
    s
}

/// Names of the systems in a schedule, in execution order (the schedule must
/// have been initialised or run).
pub fn system_names(schedule: &Schedule) -> Vec<String> {
    match schedule.systems() {
        Ok(it) => it.map(|(_, s)| s.name().to_string()).collect(),
        Err(_) => Vec::new(),
    }
}

/// The gas solve of a gridded gas model (couple, solve, couple), with the
/// Magnus force and the fluid torque as systems of their own only when they
/// are on, or `None` when the model has no gas equations (`None`,
/// `LogProfile`): then no gas system exists at all.
pub fn gas_schedule(model: GasModel, magnus: bool, fluid_torque: bool, origin: TurbulenceOrigin) -> Option<Schedule> {
    let mut s = Schedule::new(GasStep);
    s.set_executor(SingleThreadedExecutor::new());
    // Each arm names its solver (a shared fn-pointer variable would lose the system's name).
    match model {
        GasModel::None | GasModel::LogProfile => return None,
        GasModel::Column => {
            s.add_systems((fluid::couple_prepare, gas_column::column_solve, fluid::couple_finish).chain());
            if magnus {
                s.add_systems(fluid::magnus_prepare.after(fluid::couple_prepare).before(gas_column::column_solve));
            }
        }
        GasModel::SimplecKEpsilon => {
            s.add_systems((fluid::couple_prepare, gas_simplec::simplec_solve, fluid::couple_finish).chain());
            if magnus {
                s.add_systems(fluid::magnus_prepare.after(fluid::couple_prepare).before(gas_simplec::simplec_solve));
            }
        }
    }
    if fluid_torque {
        s.add_systems(fluid::fluid_torque_finish.after(fluid::couple_finish));
    }
    if origin == TurbulenceOrigin::BedSurface {
        s.add_systems(measure::follow_bed_surface.before(fluid::couple_prepare));
    }
    Some(s)
}

/// Adds what a rough bottom wall does beyond the smooth one (holding every
/// grain that touches it) to a particle-step or setup schedule, after the wall
/// contacts; a smooth wall adds nothing.
pub fn add_wall_kind(schedule: &mut Schedule, wall: BottomWall) {
    match wall {
        BottomWall::Smooth => {}
        BottomWall::Rough => {
            schedule.add_systems(integrate::hold_on_rough_wall.in_set(SubstepSet::Walls).after(contact::wall_contacts));
        }
    }
}

/// Adds the fluid forces of a gas model to the particle step: the log
/// profile's per-grain forces; nothing for `None`, and nothing for a gridded
/// gas, whose forces are frozen for the gas step (`couple_finish`) and added by
/// the second half kick.
pub fn add_fluid_forces(substep: &mut Schedule, model: GasModel) {
    match model {
        GasModel::None | GasModel::Column | GasModel::SimplecKEpsilon => {}
        GasModel::LogProfile => {
            substep.add_systems(fluid::log_profile_forces.in_set(SubstepSet::FluidForces));
        }
    }
}
