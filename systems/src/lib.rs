//! saltecs behaviour: the kernels (plain functions over slices, testable
//! without a World), the systems that call them on the ECS resources, and the
//! system sets the schedules are built from.
//!
//! One particle step (the `Substep` schedule) runs, in this order:
//! `Drift -> Bin -> Contacts -> Walls -> FluidForces -> Kick`
//! (see [`schedule::SubstepSet`]). The integrator is velocity Verlet, split into
//! a first half kick + drift and a second half kick around the force
//! evaluation: it is second order for the springs, symplectic for an undamped
//! contact (so eta = 0 returns the energy), needs one force evaluation per step,
//! and is what LAMMPS (`nve/sphere`) uses, so the two can be compared step for step.

// The kernels walk several parallel arrays by one index: an index loop says so
// more plainly than zipping five iterators.
#![allow(clippy::needless_range_loop)]

pub mod check;
pub mod contact;
pub mod fluid;
pub mod gas_column;
pub mod gas_simplec;
pub mod integrate;
pub mod measure;
pub mod neighbour;
pub mod schedule;
pub mod writeback;

pub use schedule::*;
