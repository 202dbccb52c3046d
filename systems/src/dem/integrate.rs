//! Velocity-Verlet integration of Eqs. (13)-(14), periodic wrap in x and the
//! reflective top boundary.

use bevy_ecs::prelude::*;
use rayon::prelude::*;
use saltecs_components::*;

use crate::dem::check::{self, Health};

/// Grains per rayon task: large enough that the split costs little.
pub const GRAIN_CHUNK: usize = 512;

/// First half kick `v += (F/m + g) dt/2`, `omega += T/I dt/2`, then drift `x += v dt`,
/// wrap x into `[0, width)` and reflect at the top. Returns the largest
/// (displacement since the last neighbour build / the grain's reach)^2,
/// dimensionless (see `neighbour`). Fixed grains do not move.
pub fn kick_drift_kernel(store: &mut GrainStore, p: &DemParams, dt_s: f64) -> f64 {
    let half = 0.5 * dt_s;
    let (w, h, dt, g) = (p.width_m, p.height_m, dt_s, p.gravity_m_s2);
    let GrainStore { pos, vel, omega, radius, inv_mass, inv_inertia, force, torque, pos_at_build, inv_reach2, .. } =
        store;
    pos.par_chunks_mut(GRAIN_CHUNK)
        .zip(vel.par_chunks_mut(GRAIN_CHUNK))
        .zip(omega.par_chunks_mut(GRAIN_CHUNK))
        .enumerate()
        .map(|(c, ((pos, vel), omega))| {
            let (base, n) = (c * GRAIN_CHUNK, pos.len());
            let mut max_d2 = 0.0f64;
            // Without branches (selects instead): the loop is short and a
            // mispredicted wrap or reflection cost as much as the update.
            // Every slice cut to the chunk's length, so the loop carries no
            // bounds checks (30% fewer instructions without them).
            let (vel, omega) = (&mut vel[..n], &mut omega[..n]);
            let (force, torque, inv_inertia) =
                (&force[base..base + n], &torque[base..base + n], &inv_inertia[base..base + n]);
            let (radius, pos_at_build) = (&radius[base..base + n], &pos_at_build[base..base + n]);
            let (inv_mass, inv_reach2) = (&inv_mass[base..base + n], &inv_reach2[base..base + n]);
            for l in 0..n {
                let im = inv_mass[l];
                let live = im != 0.0; // fixed grains do not move
                let mut v = vel[l] + (force[l] * im + g) * half;
                let spin = omega[l] + torque[l] * inv_inertia[l] * half;
                let mut x = pos[l] + v * dt;
                x.x -= if x.x >= w {
                    w
                } else if x.x < 0.0 {
                    -w
                } else {
                    0.0
                };
                let top = h - radius[l];
                let reflect = x.y > top;
                x.y = if reflect { 2.0 * top - x.y } else { x.y };
                v.y = if reflect { -v.y.abs() } else { v.y };
                let x = if live { x } else { pos[l] };
                vel[l] = if live { v } else { vel[l] };
                omega[l] = if live { spin } else { omega[l] };
                pos[l] = x;
                let mut d = x - pos_at_build[l];
                d.x = crate::min_image_x(d.x, w);
                max_d2 = max_d2.max(d.length_squared() * inv_reach2[l]);
            }
            max_d2
        })
        .reduce(|| 0.0, f64::max)
}

/// What the second half kick found besides the new velocities.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct KickOutcome {
    /// Some grain's new velocity or spin is not finite (see `check`).
    pub non_finite: bool,
    /// Sum of the frozen fluid forces added in this kick [N] (zero without a
    /// gridded gas; split over MPI ranks, over this rank's own grains).
    pub fluid_force_n: DVec2,
}

/// The half kick `v += (F/m + g) dt/2`, `omega += T/I dt/2` of one chunk of
/// grains (all slices start at the chunk's first grain); fixed grains do not
/// move. Returns true when a new velocity or spin is not finite.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn kick_chunk(
    vel: &mut [DVec2],
    omega: &mut [f64],
    force: &[DVec2],
    torque: &[f64],
    inv_mass: &[f64],
    inv_inertia: &[f64],
    g: DVec2,
    half: f64,
) -> bool {
    let n = vel.len();
    // All slices cut to one length, so the loop carries no bounds checks.
    let (omega, force, torque) = (&mut omega[..n], &force[..n], &torque[..n]);
    let (inv_mass, inv_inertia) = (&inv_mass[..n], &inv_inertia[..n]);
    let mut probe = 0.0f64;
    for l in 0..n {
        let im = inv_mass[l];
        let live = im != 0.0;
        let v = vel[l] + (force[l] * im + g) * half;
        let spin = omega[l] + torque[l] * inv_inertia[l] * half;
        probe += (v.x + v.y + spin) * 0.0;
        vel[l] = if live { v } else { vel[l] };
        omega[l] = if live { spin } else { omega[l] };
    }
    probe.is_nan()
}

/// Second half kick with the forces of the new positions. With a gridded gas
/// (`fluid_force` and `fluid_torque` filled for the gas step), its frozen
/// force and torque are added here first and kept in `force` and `torque`
/// for the next step's first half kick (they were a serial pass of their own
/// over every grain each particle step). The fluid forces are summed per chunk of
/// [`GRAIN_CHUNK`] grains and the chunks in order, the same sum for any
/// thread count.
///
/// This is the one place the state is checked during the steps: every force
/// (contacts, wall, fluid) reaches the state through a half kick, and the
/// first half kick and the drift add nothing but the same force, gravity and
/// `v dt` to values found finite here, so a NaN or an infinity that arises in
/// a step shows here, in that step. The check is a probe, `sum (u + v +
/// omega) * 0`: 0 while every value is finite, NaN from the first NaN or
/// infinity on; two adds and a multiply-add per grain, on values in registers.
pub fn kick_kernel(store: &mut GrainStore, p: &DemParams, dt_s: f64) -> KickOutcome {
    let half = 0.5 * dt_s;
    let g = p.gravity_m_s2;
    let GrainStore { vel, omega, inv_mass, inv_inertia, force, torque, fluid_force, fluid_torque, ghost, .. } = store;
    let n = vel.len();
    let with_fluid = !fluid_force.is_empty();
    assert!(!with_fluid || (fluid_force.len() == n && fluid_torque.len() == n));
    if !with_fluid {
        // No fluid forces: the kick as it was before they moved here (force and
        // torque only read; one pass for both cases ran the agitated bed at
        // 4.3e7 instead of 4.5e7 on two threads, medians of five).
        let non_finite = vel
            .par_chunks_mut(GRAIN_CHUNK)
            .zip(omega.par_chunks_mut(GRAIN_CHUNK))
            .enumerate()
            .map(|(c, (vel, omega))| {
                let base = c * GRAIN_CHUNK;
                let (inv_mass, inv_inertia) = (&inv_mass[base..], &inv_inertia[base..]);
                kick_chunk(vel, omega, &force[base..], &torque[base..], inv_mass, inv_inertia, g, half)
            })
            .reduce(|| false, |a, b| a | b);
        return KickOutcome { non_finite, fluid_force_n: DVec2::ZERO };
    }
    let chunks: Vec<(bool, DVec2)> = vel
        .par_chunks_mut(GRAIN_CHUNK)
        .zip(omega.par_chunks_mut(GRAIN_CHUNK))
        .zip(force.par_chunks_mut(GRAIN_CHUNK))
        .zip(torque.par_chunks_mut(GRAIN_CHUNK))
        .enumerate()
        .map(|(c, (((vel, omega), force), torque))| {
            let base = c * GRAIN_CHUNK;
            let (inv_mass, inv_inertia) = (&inv_mass[base..], &inv_inertia[base..]);
            let n = vel.len();
            let (force, torque) = (&mut force[..n], &mut torque[..n]);
            let (ff, ft) = (&fluid_force[base..base + n], &fluid_torque[base..base + n]);
            for l in 0..n {
                force[l] += ff[l];
                torque[l] += ft[l];
            }
            // Split over MPI ranks the gain is this rank's own grains' (ghosts
            // are their owners'); a second pass over the chunk's forces, still
            // in cache, in the same order as the add.
            let gain: DVec2 = match (!ghost.is_empty()).then(|| &ghost[base..base + n]) {
                None => ff.iter().fold(DVec2::ZERO, |a, &f| a + f),
                Some(ghost) => ff.iter().zip(ghost).filter(|(_, g)| !**g).fold(DVec2::ZERO, |a, (&f, _)| a + f),
            };
            (kick_chunk(vel, omega, force, torque, inv_mass, inv_inertia, g, half), gain)
        })
        .collect();
    chunks.iter().fold(KickOutcome::default(), |o, &(bad, gain)| KickOutcome {
        non_finite: o.non_finite | bad,
        fluid_force_n: o.fluid_force_n + gain,
    })
}

/// System: first half kick and drift; records the displacement for the neighbour check.
pub fn kick_drift(
    mut store: ResMut<GrainStore>,
    params: Res<DemParams>,
    steps: Res<TimeSteps>,
    mut nb: ResMut<NeighbourState>,
) {
    let d2 = kick_drift_kernel(&mut store, &params, steps.particle_step_s);
    nb.max_reach_frac2 = d2;
}

/// System: second half kick (with a gridded gas's frozen fluid forces),
/// then the clock advances by one particle step;
/// a non-finite velocity or spin is recorded in [`Health`], with the grain it
/// most likely started from ([`check::origin`]).
pub fn kick(
    mut store: ResMut<GrainStore>,
    params: Res<DemParams>,
    steps: Res<TimeSteps>,
    mut clock: ResMut<Clock>,
    mut health: ResMut<Health>,
    ledger: Option<ResMut<CouplingLedger>>,
) {
    let dt = steps.particle_step_s;
    let KickOutcome { non_finite, fluid_force_n } = kick_kernel(&mut store, &params, dt);
    // The impulse the grains received from the gas (only a gridded gas keeps a ledger).
    if let Some(mut ledger) = ledger {
        ledger.grain_gain_n_s += fluid_force_n * dt;
    }
    clock.step += 1;
    // Multiply rather than accumulate, so that time carries no round-off drift.
    clock.time_s = clock.step as f64 * dt;
    if non_finite && let Some(k) = check::origin(&store) {
        check::record(&mut health, &store, k, clock.step, dt);
    }
}

/// A rough bottom wall (Case 2): every grain that touches the wall is held
/// fixed from then on (it leaves the integration: zero inverse mass and
/// inertia, at rest). Returns how many grains it fixed now.
pub fn hold_on_rough_wall_kernel(store: &mut GrainStore) -> usize {
    let GrainStore { pos, vel, omega, radius, inv_mass, inv_inertia, .. } = store;
    let mut held = 0;
    for k in 0..pos.len() {
        if inv_mass[k] != 0.0 && radius[k] - pos[k].y > 0.0 {
            inv_mass[k] = 0.0;
            inv_inertia[k] = 0.0;
            vel[k] = DVec2::ZERO;
            omega[k] = 0.0;
            held += 1;
        }
    }
    held
}

/// System (`SubstepSet::WallKind`, after the wall contacts, only with `bottom_wall: Rough`):
/// holds the grains that touch the wall.
pub fn hold_on_rough_wall(mut store: ResMut<GrainStore>) {
    hold_on_rough_wall_kernel(&mut store);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Grains at rest without gravity, given frozen fluid forces: one kick
    /// moves each live grain by exactly `F dt / (2 m)` (the arithmetic is the
    /// kick's own, so to the last bit), keeps the fluid force in `force` for
    /// the next first half kick, leaves a fixed grain alone, and returns the
    /// sum of the fluid forces; more grains than one chunk, so chunks are summed.
    #[test]
    fn the_kick_adds_the_frozen_fluid_forces_and_sums_them() {
        let n = GRAIN_CHUNK + 3;
        let ff: Vec<DVec2> = (0..n).map(|k| DVec2::new(1e-6 * (k as f64 + 1.0), -2e-7)).collect();
        let ft: Vec<f64> = (0..n).map(|k| 1e-12 * k as f64).collect();
        let mut inv_mass = vec![2.0e7; n];
        inv_mass[5] = 0.0; // fixed
        let mut s = GrainStore {
            vel: vec![DVec2::ZERO; n],
            omega: vec![0.0; n],
            inv_mass,
            inv_inertia: vec![3.0e13; n],
            force: vec![DVec2::ZERO; n],
            torque: vec![0.0; n],
            fluid_force: ff.clone(),
            fluid_torque: ft.clone(),
            ..Default::default()
        };
        let p = DemParams { gravity_m_s2: DVec2::ZERO, ..DemParams::paper(0.01, 0.01) };
        let dt = TimeSteps::PAPER_PARTICLE_STEP_S;
        let out = kick_kernel(&mut s, &p, dt);
        let half = 0.5 * dt;
        assert!(!out.non_finite);
        for k in 0..n {
            assert_eq!(s.force[k], ff[k], "grain {k}: the fluid force is kept for the next kick");
            assert_eq!(s.torque[k], ft[k]);
            if k == 5 {
                assert_eq!((s.vel[k], s.omega[k]), (DVec2::ZERO, 0.0), "a fixed grain does not move");
            } else {
                assert_eq!(s.vel[k], ff[k] * 2.0e7 * half, "grain {k}");
                assert_eq!(s.omega[k], ft[k] * 3.0e13 * half, "grain {k}");
            }
        }
        // Summed per chunk, then the chunks: the serial sum differs by round-off only.
        let want: DVec2 = ff.iter().copied().sum();
        assert!((out.fluid_force_n - want).length() < 1e-12 * want.length(), "{:?} vs {want:?}", out.fluid_force_n);
        // Without a gridded gas nothing is added and the sum is zero.
        let mut dry = GrainStore { fluid_force: Vec::new(), fluid_torque: Vec::new(), ..s.clone() };
        dry.force.iter_mut().for_each(|f| *f = DVec2::ZERO);
        let v0 = dry.vel.clone();
        assert_eq!(kick_kernel(&mut dry, &p, dt).fluid_force_n, DVec2::ZERO);
        assert_eq!(dry.vel, v0);
    }
}
