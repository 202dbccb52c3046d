//! saltecs behaviour: the kernels (plain functions over slices, testable
//! without a World), the systems that call them on the ECS resources, and the
//! system sets the schedules are built from.
//!
//! One gas step is the `Step` schedule and one particle step the `Substep`
//! schedule, both laid out in [`schedule`]: a particle step runs
//! `Drift -> Bin -> Contacts -> Walls -> WallKind -> FluidForces -> Kick`. The integrator is velocity Verlet, split into
//! a first half kick + drift and a second half kick around the force
//! evaluation: it is second order for the springs, symplectic for an undamped
//! contact (so eta = 0 returns the energy), needs one force evaluation per step,
//! and is what LAMMPS (`nve/sphere`) uses, so the two can be compared step for step.

// The kernels walk several parallel arrays by one index: an index loop says so
// more plainly than zipping five iterators.
#![allow(clippy::needless_range_loop)]

// The layers of one gas step, each using only those before it: the
// granular core, the gas and its coupling, the sample; the schedule wires
// them into sets. `wide` first: its macro is used by the gas.
#[macro_use]
pub mod wide;
pub mod dem;
pub mod gas;
pub mod par;
pub mod sample;
pub mod schedule;

// The modules under their short names, as the rest of saltecs and users' code name them.
pub use dem::{check, contact, integrate, neighbour};
pub use gas::{column as gas_column, fluid, simplec as gas_simplec};
pub use sample::{measure, stress, writeback};

pub use schedule::*;

/// The largest of `v` and `floor`, in four lanes: a fold's one chain of
/// dependent maxima took about 4 cycles a grain, a serial part of every
/// build (8 us on one of the 2-vCPU EPYC VM's threads, agitated bed).
/// Also the pair kernel's largest overlap, chunk by chunk, and the bed
/// surface's grain diameter every gas step.
pub(crate) fn largest(v: &[f64], floor: f64) -> f64 {
    let mut m = [floor; 4];
    let lanes = v.chunks_exact(4);
    let rest = lanes.remainder();
    for c in lanes {
        for l in 0..4 {
            m[l] = m[l].max(c[l]);
        }
    }
    rest.iter().fold(m[0].max(m[1]).max(m[2].max(m[3])), |a, &b| a.max(b))
}

/// The x separation `dx` [m] brought to its minimum image in a domain
/// periodic with width `w` [m] (for |dx| < 1.5 w, which holds for grains
/// wrapped into [0, w)). A select, not a branch: the kernels that use it are
/// short loops where a mispredicted wrap cost as much as the work.
#[inline(always)]
pub fn min_image_x(dx: f64, w: f64) -> f64 {
    dx - if dx > 0.5 * w {
        w
    } else if dx < -0.5 * w {
        -w
    } else {
        0.0
    }
}

/// Unit tests' store: free grains of radius `r` [m] at `pos`, at rest, unit
/// mass and inertia, built at these positions.
#[cfg(test)]
pub(crate) fn test_store(pos: &[glam::DVec2], r: f64) -> saltecs_components::GrainStore {
    use glam::DVec2;
    let n = pos.len();
    saltecs_components::GrainStore {
        entity: vec![bevy_ecs::entity::Entity::PLACEHOLDER; n],
        id: (0..n as u32).collect(),
        pos: pos.to_vec(),
        vel: vec![DVec2::ZERO; n],
        omega: vec![0.0; n],
        radius: vec![r; n],
        inv_mass: vec![1.0; n],
        inv_inertia: vec![1.0; n],
        mass: vec![1.0; n],
        force: vec![DVec2::ZERO; n],
        torque: vec![0.0; n],
        wall_shear: vec![0.0; n],
        contacts: vec![0; n],
        pos_at_build: pos.to_vec(),
        ..Default::default()
    }
}

/// Unit tests' fixed pseudo-random sequence in [0, 1) from `seed` (a 64-bit
/// linear congruential generator, its top 53 bits): inputs that are the same
/// on every run and machine.
#[cfg(test)]
pub(crate) fn test_unit(mut seed: u64) -> impl FnMut() -> f64 {
    move || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Unit tests' bed: `cols` x `rows` grains of radius `r` [m] on a
/// triangular lattice 2% tighter than touching, jittered, so that most
/// neighbours overlap by a few micrometres and some do not touch, the bottom
/// row on the wall (some grains overlapping it); random velocities [m/s]
/// (every 97th grain fast) and spins [rad/s] from `seed`; and the paper's
/// parameters for its periodic width, with a skin of a fifth of a diameter.
#[cfg(test)]
pub(crate) fn test_lattice(
    cols: usize,
    rows: usize,
    r: f64,
    seed: u64,
) -> (saltecs_components::GrainStore, saltecs_components::DemParams) {
    use glam::DVec2;
    let w = cols as f64 * 0.98 * 2.0 * r;
    let p = saltecs_components::DemParams { skin_m: 0.2 * 2.0 * r, ..saltecs_components::DemParams::paper(w, 0.05) };
    let mut unit = test_unit(seed);
    let mut rnd = move || unit() - 0.5;
    let (dx, dy) = (w / cols as f64, w / cols as f64 * 0.866);
    let mut pos = Vec::new();
    for row in 0..rows {
        for col in 0..cols {
            let x = (col as f64 + 0.5 * (row % 2) as f64) * dx + 2e-6 * rnd();
            pos.push(DVec2::new(x.rem_euclid(w), r + row as f64 * dy + 2e-6 * rnd()));
        }
    }
    let n = pos.len();
    let vel: Vec<DVec2> = (0..n)
        .map(|k| {
            let v = if k % 97 == 0 { 5.0 } else { 0.1 }; // a few fast grains
            DVec2::new(v * rnd(), v * rnd())
        })
        .collect();
    let omega: Vec<f64> = (0..n).map(|_| 200.0 * rnd()).collect();
    (saltecs_components::GrainStore { vel, omega, ..test_store(&pos, r) }, p)
}

#[cfg(test)]
mod tests {
    #[test]
    fn min_image_takes_the_nearer_copy_across_the_seam() {
        let w = 0.01;
        assert_eq!(super::min_image_x(0.009, w), 0.009 - w); // east neighbour seen west
        assert_eq!(super::min_image_x(-0.009, w), -0.009 + w);
        assert_eq!(super::min_image_x(0.004, w), 0.004); // within half a width: unchanged
        assert_eq!(super::min_image_x(-0.004, w), -0.004);
    }

    #[test]
    fn largest_in_lanes_is_the_folds_maximum() {
        // Lengths around the four lanes, the largest in each lane and in the
        // remainder, and a floor above every value.
        for n in 0..11 {
            for top in 0..n {
                let v: Vec<f64> = (0..n).map(|k| if k == top { 9.5 } else { k as f64 * 0.25 }).collect();
                for floor in [0.0, 20.0] {
                    assert_eq!(
                        super::largest(&v, floor),
                        v.iter().copied().fold(floor, f64::max),
                        "{n} values, top {top}"
                    );
                }
            }
        }
        assert_eq!(super::largest(&[], 3.0), 3.0);
    }
}
