//! What a gas step's sample reads: the write-back of the store to the ECS
//! components, the bed surface, and the stress profile. Runs after the
//! substeps; uses the core and the gas, never the reverse.

pub mod measure;
pub mod stress;
pub mod writeback;
