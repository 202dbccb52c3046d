//! saltecs: a data-oriented ECS engine for wind-blown sand, reproducing the
//! discrete-particle model of Kang & Liu (2009).
//!
//! Data flow: a scenario file ([`scenario`]) gives the initial grains
//! ([`init`]), which become ECS entities and the cell-sorted arrays of a
//! [`sim::Simulation`]; [`run`] steps it and hands samples to [`output`].

pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod init;
#[cfg(feature = "mpi")]
pub mod mpi;
pub mod output;
pub mod probe;
pub mod probes;
pub mod ranks;
pub mod report;
pub mod run;
pub mod scenario;
pub mod settle;
pub mod sim;
pub mod sweep;

pub use arrow;
pub use bevy_ecs;
pub use cli::App;
pub use saltecs_components as components;
pub use saltecs_systems as systems;
