//! What runs, benchmarks and the command line need to know of MPI ranks,
//! with or without the `mpi` feature: a process whose bed is not split is
//! rank 0 of 1, and a sum or maximum over the ranks is its own value. So
//! the callers need no `cfg` of their own; `crate::mpi` does the splitting.

/// Whether this process runs one MPI rank's part of a split bed.
pub fn split() -> bool {
    #[cfg(feature = "mpi")]
    return crate::mpi::active();
    #[cfg(not(feature = "mpi"))]
    false
}

/// This process's rank and the number of ranks; (0, 1) when not split.
pub fn rank_and_size() -> (usize, usize) {
    #[cfg(feature = "mpi")]
    if split() {
        return crate::mpi::rank_and_size();
    }
    (0, 1)
}

/// Whether this process writes what is written once for the whole run
/// (`run.json`, `scenario.ron`, the figures a command prints).
pub fn is_rank_zero() -> bool {
    rank_and_size().0 == 0
}

/// `x` summed over the ranks, on every rank.
pub fn sum(x: f64) -> f64 {
    #[cfg(feature = "mpi")]
    if split() {
        return crate::mpi::sum_over_ranks(x);
    }
    x
}

/// The largest `x` of any rank, on every rank.
pub fn max(x: f64) -> f64 {
    #[cfg(feature = "mpi")]
    if split() {
        return crate::mpi::max_over_ranks(x);
    }
    x
}

/// True on every rank when `flag` is true on any: a decision all ranks must
/// take together (a signal or a clock reaches them at different steps).
pub fn any(flag: bool) -> bool {
    max(flag as u8 as f64) > 0.0
}

/// Each rank's `value`, in rank order, on rank 0 (`None` on the others).
pub fn gather_json(value: &serde_json::Value) -> Option<Vec<serde_json::Value>> {
    #[cfg(feature = "mpi")]
    if split() {
        return crate::mpi::gather_json(value);
    }
    Some(vec![value.clone()])
}

/// The grains of the whole bed: every rank's own, ghosts left out.
pub fn total_grains(sim: &crate::sim::Simulation) -> usize {
    let store = sim.world.resource::<saltecs_components::GrainStore>();
    sum((0..store.len()).filter(|&k| store.is_own(k)).count() as f64) as usize
}

/// The slowest rank's time in the exchanges between ranks [s] (0 when not split).
pub fn exchange_seconds(sim: &crate::sim::Simulation) -> f64 {
    #[cfg(feature = "mpi")]
    if split() {
        return max(crate::mpi::stats(sim).seconds);
    }
    let _ = sim;
    0.0
}

/// A peak memory [bytes] of each rank, added up (every rank takes part,
/// whatever it could read; `None` when none could).
pub fn summed_memory(bytes: Option<u64>) -> Option<u64> {
    Some(sum(bytes.unwrap_or(0) as f64) as u64).filter(|&m| m > 0)
}
