//! Velocity-Verlet integration of Eqs. (13)-(14), periodic wrap in x and the
//! reflective top boundary.

use bevy_ecs::prelude::*;
use saltecs_components::*;

use crate::dem::check::{self, Health};
use crate::dem::contact::{
    ContactModel, Linear, SecondSums, WallChunk, WallSums, pair_kernel, record_pairs, record_wall, then_wall,
    wall_chunk,
};
use crate::par::{LayoutCache, Lever, owned_pieces, piece_layout};
use crate::schedule::SetupPass;

/// Grains per piece of the per-grain passes (`par::owned_pieces`): large
/// enough that handing one out costs little.
pub const GRAIN_CHUNK: usize = 512;

/// First half kick `v += (F/m + g) dt/2`, `omega += T/I dt/2`, then drift `x += v dt`,
/// wrap x into `[0, width)` and reflect at the top. Returns the largest
/// (displacement since the last neighbour build / the grain's reach)^2,
/// dimensionless (see `neighbour`). Fixed grains do not move.
pub fn kick_drift_kernel(store: &mut GrainStore, p: &DemParams, dt_s: f64) -> f64 {
    let step = DriftStep { w: p.width_m, h: p.height_m, dt: dt_s, g: p.gravity_m_s2, half: 0.5 * dt_s };
    let GrainStore { pos, vel, omega, radius, inv_mass, inv_inertia, force, torque, pos_at_build, inv_reach2, .. } =
        store;
    let all = DriftChunk { force, torque, inv_inertia, radius, pos_at_build, inv_mass, inv_reach2 };
    let pieces: Vec<_> =
        pos.chunks_mut(GRAIN_CHUNK).zip(vel.chunks_mut(GRAIN_CHUNK)).zip(omega.chunks_mut(GRAIN_CHUNK)).collect();
    owned_pieces(pieces, |c, ((pos, vel), omega)| {
        let base = c * GRAIN_CHUNK;
        kick_drift_widest(pos, vel, omega, &all.range(base, base + pos.len()), &step)
    })
    .into_iter()
    .fold(0.0, f64::max)
}

/// The constants of one first half kick and drift: periodic width [m], top
/// [m], particle step [s], gravity [m/s^2], half the step [s].
#[derive(Clone, Copy)]
struct DriftStep {
    w: f64,
    h: f64,
    dt: f64,
    g: DVec2,
    half: f64,
}

/// The read-only per-grain arrays of one chunk of [`kick_drift_kernel`].
struct DriftChunk<'a> {
    force: &'a [DVec2],
    torque: &'a [f64],
    inv_inertia: &'a [f64],
    radius: &'a [f64],
    pos_at_build: &'a [DVec2],
    inv_mass: &'a [f64],
    inv_reach2: &'a [f64],
}

impl<'a> DriftChunk<'a> {
    /// Grains `from..to` of every array.
    fn range(&self, from: usize, to: usize) -> DriftChunk<'a> {
        DriftChunk {
            force: &self.force[from..to],
            torque: &self.torque[from..to],
            inv_inertia: &self.inv_inertia[from..to],
            radius: &self.radius[from..to],
            pos_at_build: &self.pos_at_build[from..to],
            inv_mass: &self.inv_mass[from..to],
            inv_reach2: &self.inv_reach2[from..to],
        }
    }
}

/// One chunk of [`kick_drift_kernel`]; returns its largest reach fraction squared.
#[inline(always)]
fn kick_drift_chunk(pos: &mut [DVec2], vel: &mut [DVec2], omega: &mut [f64], c: &DriftChunk, s: &DriftStep) -> f64 {
    let DriftStep { w, h, dt, g, half } = *s;
    let n = pos.len();
    let mut max_d2 = 0.0f64;
    // Selects, not branches, in the source: the loop is short and a
    // mispredicted wrap or reflection cost as much as the update (LLVM still
    // branches on some; the AVX2 code has no branch). Every slice cut to the chunk's length, so the loop carries no
    // bounds checks (30% fewer instructions without them).
    let (vel, omega) = (&mut vel[..n], &mut omega[..n]);
    let (force, torque, inv_inertia) = (&c.force[..n], &c.torque[..n], &c.inv_inertia[..n]);
    let (radius, pos_at_build) = (&c.radius[..n], &c.pos_at_build[..n]);
    let (inv_mass, inv_reach2) = (&c.inv_mass[..n], &c.inv_reach2[..n]);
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
}

/// [`kick_drift_chunk`] in AVX2 where the CPU has it (checked at run time;
/// std caches the answer), else the scalar code; the same bits ([`avx2`]).
#[inline(always)]
fn kick_drift_widest(pos: &mut [DVec2], vel: &mut [DVec2], omega: &mut [f64], c: &DriftChunk, s: &DriftStep) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { avx2::kick_drift_chunk(pos, vel, omega, c, s) };
    }
    kick_drift_chunk(pos, vel, omega, c, s)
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

impl KickOutcome {
    /// The outcome of the chunks so far, then that of the next chunk
    /// (folded in chunk order: the same sum for any thread count).
    fn then(self, next: KickOutcome) -> KickOutcome {
        KickOutcome {
            non_finite: self.non_finite | next.non_finite,
            fluid_force_n: self.fluid_force_n + next.fluid_force_n,
        }
    }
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

/// [`kick_chunk`] in AVX2 where the CPU has it, else the scalar code; the same bits ([`avx2`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn kick_widest(
    vel: &mut [DVec2],
    omega: &mut [f64],
    force: &[DVec2],
    torque: &[f64],
    inv_mass: &[f64],
    inv_inertia: &[f64],
    g: DVec2,
    half: f64,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { avx2::kick_chunk(vel, omega, force, torque, inv_mass, inv_inertia, g, half) };
    }
    kick_chunk(vel, omega, force, torque, inv_mass, inv_inertia, g, half)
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
        let pieces: Vec<_> = vel.chunks_mut(GRAIN_CHUNK).zip(omega.chunks_mut(GRAIN_CHUNK)).collect();
        let non_finite = owned_pieces(pieces, |c, (vel, omega)| {
            let base = c * GRAIN_CHUNK;
            let (inv_mass, inv_inertia) = (&inv_mass[base..], &inv_inertia[base..]);
            let (force, torque) = (&force[base..], &torque[base..]);
            kick_widest(vel, omega, force, torque, inv_mass, inv_inertia, g, half)
        })
        .into_iter()
        .any(|bad| bad);
        return KickOutcome { non_finite, fluid_force_n: DVec2::ZERO };
    }
    let pieces: Vec<_> = vel
        .chunks_mut(GRAIN_CHUNK)
        .zip(omega.chunks_mut(GRAIN_CHUNK))
        .zip(force.chunks_mut(GRAIN_CHUNK))
        .zip(torque.chunks_mut(GRAIN_CHUNK))
        .collect();
    let fluid = FluidChunk { fluid_force, fluid_torque, ghost };
    let chunks = owned_pieces(pieces, |c, (((vel, omega), force), torque)| {
        let base = c * GRAIN_CHUNK;
        let (inv_mass, inv_inertia) = (&inv_mass[base..], &inv_inertia[base..]);
        fluid.kick(base, vel, omega, force, torque, inv_mass, inv_inertia, g, half)
    });
    chunks.into_iter().fold(KickOutcome::default(), KickOutcome::then)
}

/// The frozen fluid forces [N] and torques [N m] of a gridded gas (empty
/// without one), and which grains are ghosts (empty when the bed is not
/// split), for the half kick
/// of one chunk at a time ([`FluidChunk::kick`]).
struct FluidChunk<'a> {
    fluid_force: &'a [DVec2],
    fluid_torque: &'a [f64],
    ghost: &'a [bool],
}

impl FluidChunk<'_> {
    /// The half kick of the grains `base..base + vel.len()` (`vel`, `omega`,
    /// `force` and `torque` are the chunk's; `inv_mass` and `inv_inertia`
    /// start at its first grain) with the frozen fluid forces added to the
    /// chunk's forces first; the outcome's fluid force is the sum over the
    /// chunk's own grains. Without fluid forces (no gridded gas), the plain
    /// kick, with a fluid force of zero.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn kick(
        &self,
        base: usize,
        vel: &mut [DVec2],
        omega: &mut [f64],
        force: &mut [DVec2],
        torque: &mut [f64],
        inv_mass: &[f64],
        inv_inertia: &[f64],
        g: DVec2,
        half: f64,
    ) -> KickOutcome {
        let n = vel.len();
        if self.fluid_force.is_empty() {
            let non_finite = kick_widest(vel, omega, force, torque, inv_mass, inv_inertia, g, half);
            return KickOutcome { non_finite, fluid_force_n: DVec2::ZERO };
        }
        let (force, torque) = (&mut force[..n], &mut torque[..n]);
        let (ff, ft) = (&self.fluid_force[base..base + n], &self.fluid_torque[base..base + n]);
        for l in 0..n {
            force[l] += ff[l];
            torque[l] += ft[l];
        }
        // Split over MPI ranks the gain is this rank's own grains' (ghosts
        // are their owners'); a second pass over the chunk's forces, still
        // in cache, in the same order as the add.
        let gain: DVec2 = match (!self.ghost.is_empty()).then(|| &self.ghost[base..base + n]) {
            None => ff.iter().fold(DVec2::ZERO, |a, &f| a + f),
            Some(ghost) => ff.iter().zip(ghost).filter(|(_, g)| !**g).fold(DVec2::ZERO, |a, (&f, _)| a + f),
        };
        let (force, torque) = (&*force, &*torque);
        let non_finite = kick_widest(vel, omega, force, torque, inv_mass, inv_inertia, g, half);
        KickOutcome { non_finite, fluid_force_n: gain }
    }
}

/// The half kick and the drift in AVX2, two grains a vector: a grain's `x`
/// and `y` side by side, as `DVec2` lays them out. LLVM does not vectorise
/// the scalar loops (its cost model rejects the interleaved `x, y`), and
/// they were a quarter of a one-thread step on the agitated bed at about
/// 100 instructions per grain. Each lane does the scalar code's operations
/// in its order (no fused multiply-add; `x` lanes subtract the wrap, `y`
/// lanes subtract zero, which changes no bit), so the results are the same
/// to the bit: `tests::the_avx2_half_kicks_and_drift_are_the_scalar_ones_to_the_bit`.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{DVec2, DriftChunk, DriftStep};

    // A `DVec2` is `x` then `y`, two f64: a slice of n of them is 2n f64.
    const _: () = assert!(std::mem::size_of::<DVec2>() == 16 && std::mem::offset_of!(DVec2, y) == 8);

    /// `[a, a, b, b]`: one value per grain, in both of its lanes.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn pair(a: f64, b: f64) -> __m256d {
        _mm256_setr_pd(a, a, b, b)
    }

    /// `if mask { b } else { a }`, lane by lane.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn select(mask: __m256d, b: __m256d, a: __m256d) -> __m256d {
        _mm256_blendv_pd(a, b, mask)
    }

    /// The half kick of two grains' spins from `omega` on, `omega + torque
    /// inv_inertia dt/2` (`half`: dt/2 in both lanes), stored where the grain
    /// is not fixed (`inv_mass != 0`); returns the new spins, a fixed grain's
    /// too, as the scalar code computes them. In lanes, not a loop over the
    /// two grains: that loop's control was about 6 of a settled-bed particle
    /// step's 382 instructions (callgrind).
    ///
    /// SAFETY: the four pointers are valid for two `f64`s each.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn kick_spins(
        omega: *mut f64,
        torque: *const f64,
        inv_inertia: *const f64,
        inv_mass: *const f64,
        half: __m128d,
    ) -> __m128d {
        unsafe {
            let (w0, t, ii) = (_mm_loadu_pd(omega), _mm_loadu_pd(torque), _mm_loadu_pd(inv_inertia));
            let spin = _mm_add_pd(w0, _mm_mul_pd(_mm_mul_pd(t, ii), half));
            // Not equal, unordered, as the scalar `!=`.
            let live = _mm_cmpneq_pd(_mm_loadu_pd(inv_mass), _mm_setzero_pd());
            _mm_storeu_pd(omega, _mm_blendv_pd(w0, spin, live));
            spin
        }
    }

    /// `super::kick_drift_chunk`, two grains at a time (the last one of an
    /// odd chunk by the scalar code).
    #[target_feature(enable = "avx2")]
    pub(super) fn kick_drift_chunk(
        pos: &mut [DVec2],
        vel: &mut [DVec2],
        omega: &mut [f64],
        c: &DriftChunk,
        s: &DriftStep,
    ) -> f64 {
        let DriftStep { w, h, dt, g, half } = *s;
        let n = pos.len();
        assert!(vel.len() == n && omega.len() == n && c.force.len() == n && c.torque.len() == n);
        assert!(c.inv_inertia.len() == n && c.radius.len() == n && c.pos_at_build.len() == n);
        assert!(c.inv_mass.len() == n && c.inv_reach2.len() == n);
        let even = n - n % 2;
        // SAFETY: the CPU has AVX2 (this function's callers check); every
        // index below is under n, the length of every slice (asserted).
        unsafe {
            let (pp, vp) = (pos.as_mut_ptr() as *mut f64, vel.as_mut_ptr() as *mut f64);
            let (fp, bp) = (c.force.as_ptr() as *const f64, c.pos_at_build.as_ptr() as *const f64);
            let (vhalf, vdt, zero) = (_mm256_set1_pd(half), _mm256_set1_pd(dt), _mm256_setzero_pd());
            let vg = _mm256_setr_pd(g.x, g.y, g.x, g.y);
            let (vw, vnegw) = (_mm256_set1_pd(w), _mm256_set1_pd(-w));
            let (vhw, vneghw) = (_mm256_set1_pd(0.5 * w), _mm256_set1_pd(-0.5 * w));
            let xs = _mm256_castsi256_pd(_mm256_setr_epi64x(-1, 0, -1, 0));
            let ys = _mm256_castsi256_pd(_mm256_setr_epi64x(0, -1, 0, -1));
            let (two, sign) = (_mm256_set1_pd(2.0), _mm256_set1_pd(-0.0));
            let (mut vmax, vhalf2) = (zero, _mm_set1_pd(half));
            for k in 0..even / 2 {
                let l = 2 * k;
                let im = pair(*c.inv_mass.get_unchecked(l), *c.inv_mass.get_unchecked(l + 1));
                let live = _mm256_cmp_pd::<_CMP_NEQ_UQ>(im, zero);
                let (v0, f, p0) =
                    (_mm256_loadu_pd(vp.add(2 * l)), _mm256_loadu_pd(fp.add(2 * l)), _mm256_loadu_pd(pp.add(2 * l)));
                // v = vel + (force im + g) dt/2; x = pos + v dt
                let mut v = _mm256_add_pd(v0, _mm256_mul_pd(_mm256_add_pd(_mm256_mul_pd(f, im), vg), vhalf));
                let mut x = _mm256_add_pd(p0, _mm256_mul_pd(v, vdt));
                // x -= w if x >= w, -w if x < 0 (x lanes only)
                let wrap = select(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(x, vw),
                    vw,
                    select(_mm256_cmp_pd::<_CMP_LT_OQ>(x, zero), vnegw, zero),
                );
                x = _mm256_sub_pd(x, _mm256_and_pd(wrap, xs));
                // y above the top: y = 2 top - y, v_y = -|v_y|
                let top = pair(h - *c.radius.get_unchecked(l), h - *c.radius.get_unchecked(l + 1));
                let reflect = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(x, top), ys);
                x = select(reflect, _mm256_sub_pd(_mm256_mul_pd(two, top), x), x);
                v = select(reflect, _mm256_or_pd(v, sign), v);
                let x = select(live, x, p0);
                _mm256_storeu_pd(vp.add(2 * l), select(live, v, v0));
                _mm256_storeu_pd(pp.add(2 * l), x);
                let (om, tq) = (omega.as_mut_ptr().add(l), c.torque.as_ptr().add(l));
                kick_spins(om, tq, c.inv_inertia.as_ptr().add(l), c.inv_mass.as_ptr().add(l), vhalf2);
                // (displacement since the build, x by minimum image)^2 / reach^2
                let mut d = _mm256_sub_pd(x, _mm256_loadu_pd(bp.add(2 * l)));
                let image = select(
                    _mm256_cmp_pd::<_CMP_GT_OQ>(d, vhw),
                    vw,
                    select(_mm256_cmp_pd::<_CMP_LT_OQ>(d, vneghw), vnegw, zero),
                );
                d = _mm256_sub_pd(d, _mm256_and_pd(image, xs));
                let dd = _mm256_mul_pd(d, d);
                let d2 = _mm256_mul_pd(
                    _mm256_hadd_pd(dd, dd),
                    pair(*c.inv_reach2.get_unchecked(l), *c.inv_reach2.get_unchecked(l + 1)),
                );
                // max_pd(new, old) keeps old where new is NaN, as f64::max does.
                vmax = _mm256_max_pd(d2, vmax);
            }
            let mut lanes = [0.0f64; 4];
            _mm256_storeu_pd(lanes.as_mut_ptr(), vmax);
            let head = lanes.iter().fold(0.0f64, |m, &v| m.max(v));
            if even == n {
                return head;
            }
            let (pos, vel, omega) = (&mut pos[even..], &mut vel[even..], &mut omega[even..]);
            head.max(super::kick_drift_chunk(pos, vel, omega, &c.range(even, n), s))
        }
    }

    /// `super::kick_chunk`, two grains at a time (the last one of an odd
    /// chunk by the scalar code); the same probe, `sum (u + v + omega) * 0`.
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    pub(super) fn kick_chunk(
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
        assert!(omega.len() >= n && force.len() >= n && torque.len() >= n);
        assert!(inv_mass.len() >= n && inv_inertia.len() >= n);
        let even = n - n % 2;
        // SAFETY: the CPU has AVX2 (this function's callers check); every
        // index below is under n, at most every slice's length (asserted).
        unsafe {
            let (vp, fp) = (vel.as_mut_ptr() as *mut f64, force.as_ptr() as *const f64);
            let (vhalf, zero) = (_mm256_set1_pd(half), _mm256_setzero_pd());
            let vg = _mm256_setr_pd(g.x, g.y, g.x, g.y);
            let (mut probe, vhalf2) = (zero, _mm_set1_pd(half));
            for k in 0..even / 2 {
                let l = 2 * k;
                let im = pair(*inv_mass.get_unchecked(l), *inv_mass.get_unchecked(l + 1));
                let live = _mm256_cmp_pd::<_CMP_NEQ_UQ>(im, zero);
                let (v0, f) = (_mm256_loadu_pd(vp.add(2 * l)), _mm256_loadu_pd(fp.add(2 * l)));
                let v = _mm256_add_pd(v0, _mm256_mul_pd(_mm256_add_pd(_mm256_mul_pd(f, im), vg), vhalf));
                let (om, tq) = (omega.as_mut_ptr().add(l), torque.as_ptr().add(l));
                let spin = kick_spins(om, tq, inv_inertia.as_ptr().add(l), inv_mass.as_ptr().add(l), vhalf2);
                // Each grain's spin in its two lanes, as `pair` lays them out.
                let spin = _mm256_permute4x64_pd::<0b01_01_00_00>(_mm256_castpd128_pd256(spin));
                // (u + v) + omega in lanes 0 and 2; * 0: zero while finite.
                let sum = _mm256_add_pd(_mm256_hadd_pd(v, v), spin);
                probe = _mm256_add_pd(probe, _mm256_mul_pd(sum, zero));
                _mm256_storeu_pd(vp.add(2 * l), select(live, v, v0));
            }
            let mut lanes = [0.0f64; 4];
            _mm256_storeu_pd(lanes.as_mut_ptr(), probe);
            let bad = lanes.iter().any(|p| p.is_nan());
            if even == n {
                return bad;
            }
            let (vel, omega) = (&mut vel[even..], &mut omega[even..]);
            let (force, torque, inv_mass, inv_inertia) =
                (&force[even..], &torque[even..], &inv_mass[even..], &inv_inertia[even..]);
            super::kick_chunk(vel, omega, force, torque, inv_mass, inv_inertia, g, half) | bad
        }
    }
}

/// System: first half kick and drift; records the displacement for the neighbour check.
pub fn kick_drift(
    mut store: ResMut<GrainStore>,
    params: Res<DemParams>,
    steps: Res<TimeSteps>,
    mut nb: ResMut<NeighbourState>,
    ahead: Option<ResMut<DriftAhead>>,
) {
    // Done by the fused pass at the end of the last particle step.
    if let Some(mut ahead) = ahead.filter(|a| a.done) {
        ahead.done = false;
        return;
    }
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
    let outcome = kick_kernel(&mut store, &params, dt);
    after_kick(outcome, &store, dt, &mut clock, &mut health, ledger);
}

/// What follows a second half kick: the impulse from the gas into its
/// ledger, the clock one particle step on, a non-finite state recorded.
fn after_kick(
    KickOutcome { non_finite, fluid_force_n }: KickOutcome,
    store: &GrainStore,
    dt: f64,
    clock: &mut Clock,
    health: &mut Health,
    ledger: Option<ResMut<CouplingLedger>>,
) {
    // The impulse the grains received from the gas (only a gridded gas keeps a ledger).
    if let Some(mut ledger) = ledger {
        ledger.grain_gain_n_s += fluid_force_n * dt;
    }
    clock.step += 1;
    // Multiply rather than accumulate, so that time carries no round-off drift.
    clock.time_s = clock.step as f64 * dt;
    if non_finite && let Some(k) = check::origin(store) {
        check::record(health, store, k, clock.step, dt);
    }
}

/// How far [`forces_and_kick_kernel`] goes after the forces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Then {
    /// Nothing (the set-up pass: the forces at t = 0, no kick).
    Stop,
    /// The second half kick.
    Kick,
    /// The second half kick, then the next particle step's first half kick
    /// and drift ([`kick_drift_kernel`]), for a particle step that another
    /// follows in the same gas step with nothing between ([`DriftAhead`]).
    KickAndDrift,
}

/// What [`forces_and_kick_kernel`] found.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FusedOutcome {
    /// The wall's sums: contacts, largest overlap [m], force on the grains [N].
    pub wall: WallSums,
    /// The second half kick's outcome (default without the kick).
    pub kick: KickOutcome,
    /// The drift's largest (displacement / reach)^2, as [`kick_drift_kernel`]
    /// returns it (None without the drift).
    pub reach_frac2: Option<f64>,
}

/// The pair forces' sums, the bottom wall and the second half kick in one
/// pass over the grains, chunk by chunk (each chunk's sums, then its wall
/// contacts, then its kick, and with [`Then::KickAndDrift`] the next
/// particle step's first half kick and drift), for a particle step in which
/// nothing runs between them (`schedule::Core::Fused`). Each grain sees the
/// same operations in the same order as through [`sum_pair_forces_kernel`],
/// [`wall_kernel`], [`kick_kernel`] and [`kick_drift_kernel`], and the sums
/// are folded in the same chunk order, so the numbers are the same to the
/// bit; the threads meet once where they met two or three times, and the
/// wall contacts, a few chunks at the bottom of the bed that ran on one
/// thread, run beside the other chunks. A chunk whose kick left a value not
/// finite is not drifted (the run stops at this step, and the failure is
/// described from the state the kick left, as without the drift).
///
/// [`sum_pair_forces_kernel`]: crate::dem::contact::sum_pair_forces_kernel
/// [`wall_kernel`]: crate::dem::contact::wall_kernel
pub fn forces_and_kick_kernel(
    store: &mut GrainStore,
    pairs: &PairList,
    p: &DemParams,
    dt_s: f64,
    then: Then,
) -> FusedOutcome {
    match p.law {
        ContactLaw::Linear => forces_and_kick_with(store, pairs, p, dt_s, then, Linear),
        ContactLaw::HertzMindlin(h) => forces_and_kick_with(store, pairs, p, dt_s, then, h),
    }
}

/// One piece of the fused pass: its first grain, and its grains' force,
/// torque, wall history, velocity, spin and position.
type FusedPiece<'a> =
    (usize, &'a mut [DVec2], &'a mut [f64], &'a mut [f64], &'a mut [DVec2], &'a mut [f64], &'a mut [DVec2]);

thread_local! {
    /// The fused pass's last piece layout, on the thread that led it.
    static FUSED_LAYOUT: std::cell::RefCell<LayoutCache> = std::cell::RefCell::default();
}

/// [`forces_and_kick_kernel`] for one law.
fn forces_and_kick_with<L: ContactModel>(
    store: &mut GrainStore,
    pairs: &PairList,
    p: &DemParams,
    dt_s: f64,
    then: Then,
    law: L,
) -> FusedOutcome {
    const { assert!(L::HISTORY == 1, "the store keeps one wall history scalar per grain") };
    let (half, g) = (0.5 * dt_s, p.gravity_m_s2);
    let step = DriftStep { w: p.width_m, h: p.height_m, dt: dt_s, g, half };
    let GrainStore {
        pos,
        vel,
        omega,
        radius,
        mass,
        inv_mass,
        inv_inertia,
        force,
        torque,
        wall_shear,
        wall_reach_end,
        fluid_force,
        fluid_torque,
        ghost,
        pos_at_build,
        inv_reach2,
        ..
    } = store;
    let n = vel.len();
    assert!(torque.len() == n && radius.len() == n && wall_shear.len() == n && pos.len() == n);
    let with_fluid = !fluid_force.is_empty();
    assert!(!with_fluid || (fluid_force.len() == n && fluid_torque.len() == n));
    let sums = SecondSums::of(pairs, n);
    // The wall pass's grains (`wall_kernel`): those before the wall reach's end.
    let end = wall_reach_end.unwrap_or(usize::MAX).min(n);
    let fluid = FluidChunk { fluid_force, fluid_torque, ghost };
    let (radius, mass, inv_mass, inv_inertia) = (&radius[..], &mass[..], &inv_mass[..], &inv_inertia[..]);
    let (pos_at_build, inv_reach2) = (&pos_at_build[..], &inv_reach2[..]);
    // Each thread's range ends in quarter chunks (`par::piece_layout`): a
    // whole chunk, about 7 us on the peer's beds, was most of the phase end's
    // wait. Only above the wall's grains, whose sums are folded by chunk, and
    // without fluid forces, whose sum is too (the fold is otherwise a count,
    // a maximum and sums of zeros: the same numbers).
    let whole_below = if with_fluid { n } else { end };
    let layout = FUSED_LAYOUT.with_borrow_mut(|kept| {
        let cut = |moves: &[i64]| piece_layout(n, GRAIN_CHUNK, GRAIN_CHUNK / 4, whole_below, sums.work_before(), moves);
        kept.get(&pairs.parts().first, pairs.builds, n, whole_below, cut)
    });
    let starts = &layout.starts;
    // Sized at once, and cut in a plain loop: six zipped `split_at_bounds`
    // were about 200 instructions a piece of the leader's serial time
    // (callgrind, agitated bed), this is about 100. Cut by each piece itself
    // from shared arrays, as the pair kernel's are, the pass took about 1 000
    // instructions a piece more on one thread (not the cutting: the body's
    // code came out worse, where, not found).
    let mut pieces: Vec<FusedPiece> = Vec::with_capacity(starts.len() - 1);
    let mut rest = (&mut force[..], &mut torque[..], &mut wall_shear[..], &mut vel[..], &mut omega[..], &mut pos[..]);
    for w in starts.windows(2) {
        let len = w[1] - w[0];
        let (f, t, s, v, o, x);
        (f, rest.0) = std::mem::take(&mut rest.0).split_at_mut(len);
        (t, rest.1) = std::mem::take(&mut rest.1).split_at_mut(len);
        (s, rest.2) = std::mem::take(&mut rest.2).split_at_mut(len);
        (v, rest.3) = std::mem::take(&mut rest.3).split_at_mut(len);
        (o, rest.4) = std::mem::take(&mut rest.4).split_at_mut(len);
        (x, rest.5) = std::mem::take(&mut rest.5).split_at_mut(len);
        pieces.push((w[0], f, t, s, v, o, x));
    }
    let run = |_, (base, force, torque, wall_shear, vel, omega, pos): FusedPiece| {
        let len = force.len();
        sums.chunk(base, force, torque, radius);
        let w = end.saturating_sub(base).min(len);
        let mut out = FusedOutcome::default();
        if w > 0 {
            let (radius, mass) = (&radius[base..], &mass[base..]);
            let grains = WallChunk { pos, vel, omega, radius, mass };
            out.wall = wall_chunk(&law, p, dt_s, grains, &mut force[..w], &mut torque[..w], &mut wall_shear[..w]);
        }
        if then == Then::Stop {
            return out;
        }
        let (inv_mass, inv_inertia) = (&inv_mass[base..], &inv_inertia[base..]);
        out.kick = fluid.kick(base, vel, omega, force, torque, inv_mass, inv_inertia, g, half);
        if then == Then::KickAndDrift && !out.kick.non_finite {
            let all = DriftChunk {
                force,
                torque,
                inv_inertia,
                radius: &radius[base..],
                pos_at_build: &pos_at_build[base..],
                inv_mass,
                inv_reach2: &inv_reach2[base..],
            };
            out.reach_frac2 = Some(kick_drift_widest(pos, vel, omega, &all.range(0, len), &step));
        }
        out
    };
    let chunks = layout.pieces(pieces, run);
    let drift = then == Then::KickAndDrift;
    chunks.into_iter().fold(FusedOutcome { reach_frac2: drift.then_some(0.0), ..Default::default() }, |a, c| {
        FusedOutcome {
            wall: then_wall(a.wall, c.wall),
            kick: a.kick.then(c.kick),
            reach_frac2: a.reach_frac2.map(|m| c.reach_frac2.map_or(m, |x| m.max(x))),
        }
    })
}

/// The next particle step's first half kick and drift, done ahead by the
/// fused pass ([`contacts_and_kick`]) in a scene where nothing runs between
/// the second half kick and the next first half kick (no MPI ranks to agree
/// with, nothing a user added there): the threads then meet twice a
/// particle step, not three times. Present only in such a scene.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DriftAhead {
    /// Whether another particle step follows in this gas step (set by
    /// `schedule::run_substeps`): the last one does not drift ahead, since
    /// the gas and the probes see the state after its kick.
    pub another_follows: bool,
    /// Whether the pass drifted ahead: the next [`kick_drift`] has nothing to do.
    pub done: bool,
}

/// System (`schedule::Core::Fused`): the pair contacts, the pair forces'
/// sums, the bottom wall and the second half kick ([`pair_kernel`], then
/// [`forces_and_kick_kernel`]), with what `pair_contacts`, `sum_pair_forces`, `wall_contacts` and `kick`
/// do besides, and the next particle step's first half kick and drift when
/// [`DriftAhead`] allows; in the set-up pass, no kick. One system, not the
/// pair contacts and the fused pass: the executor's switch between two was
/// about 0.7 us of the leader's serial time a particle step.
///
/// [`pair_kernel`]: crate::dem::contact::pair_kernel
#[allow(clippy::too_many_arguments)]
pub fn contacts_and_kick(
    mut store: ResMut<GrainStore>,
    mut pairs: ResMut<PairList>,
    params: Res<DemParams>,
    steps: Res<TimeSteps>,
    mut stats: ResMut<StepStats>,
    wall_ledger: Option<ResMut<WallLedger>>,
    (mut clock, mut health, ledger): (ResMut<Clock>, ResMut<Health>, Option<ResMut<CouplingLedger>>),
    (setup, ahead, mut nb): (Option<Res<SetupPass>>, Option<ResMut<DriftAhead>>, ResMut<NeighbourState>),
) {
    let dt = steps.particle_step_s;
    let then = match (&setup, &ahead) {
        (Some(_), _) => Then::Stop,
        (None, Some(a)) if a.another_follows && Lever::DriftAhead.is_on() => Then::KickAndDrift,
        (None, _) => Then::Kick,
    };
    record_pairs(&mut stats, pair_kernel(&mut store, &mut pairs, &params, dt));
    let out = forces_and_kick_kernel(&mut store, &pairs, &params, dt, then);
    record_wall(&mut stats, wall_ledger, out.wall, dt);
    if then != Then::Stop {
        after_kick(out.kick, &store, dt, &mut clock, &mut health, ledger);
    }
    if let (Some(d2), Some(mut ahead)) = (out.reach_frac2, ahead) {
        nb.max_reach_frac2 = d2;
        ahead.done = true;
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

    /// The fused pass (pair sums, wall, kick, and the next step's first half
    /// kick and drift, chunk by chunk) gives the separate kernels' numbers
    /// to the bit: forces, torques, velocities, spins, positions, wall
    /// histories and the sums, for both laws, with and without frozen fluid
    /// forces, on one thread and on three (the chunks then on several
    /// threads), with and without the drift, and without the kick (the
    /// set-up pass). The bed lies on the wall, so the wall adds to forces
    /// the pair sums made; done in the other order the round-off differs.
    #[test]
    fn the_fused_forces_and_kick_are_the_separate_kernels_to_the_bit() {
        use crate::dem::contact::{pair_kernel, sum_pair_forces_kernel, wall_kernel};
        let dt = TimeSteps::PAPER_PARTICLE_STEP_S;
        let (base, p) = crate::test_lattice(60, 60, 1.65e-4, 777);
        let p = DemParams { gravity_m_s2: DVec2::new(0.0, -9.81), ..p };
        let n = base.len();
        assert!(n >= 6 * GRAIN_CHUNK, "chunks for three threads");
        let hertz = ContactLaw::HertzMindlin(HertzMindlin { normal_pa: 7e6, tangential_pa: 9e6, alpha: 0.25 });
        let bits = |v: &[DVec2]| v.iter().map(|p| (p.x.to_bits(), p.y.to_bits())).collect::<Vec<_>>();
        let fbits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        // The first grain where two arrays differ in a bit (None: none).
        fn first_diff<T: PartialEq>(a: Vec<T>, b: Vec<T>) -> Option<usize> {
            (a.len() != b.len()).then_some(0).or_else(|| a.iter().zip(&b).position(|(x, y)| x != y))
        }
        for (law, fluid, threads, then) in [
            (ContactLaw::Linear, false, 1, Then::Kick),
            (ContactLaw::Linear, true, 3, Then::KickAndDrift),
            (hertz, false, 3, Then::Kick),
            (hertz, true, 1, Then::KickAndDrift),
            (ContactLaw::Linear, false, 3, Then::KickAndDrift),
            (ContactLaw::Linear, false, 3, Then::Stop),
        ] {
            let p = DemParams { law, ..p };
            let mut s = base.clone();
            s.inv_mass[7] = 0.0; // a fixed grain
            // Real masses, so that a kick moves the grains by a fraction of their reach.
            for k in (0..n).filter(|&k| k != 7) {
                s.mass[k] = 3.9e-8;
                s.inv_mass[k] = 1.0 / 3.9e-8;
                s.inv_inertia[k] = 1.0 / (0.1 * 3.9e-8 * 1.65e-4 * 1.65e-4);
            }
            if fluid {
                s.fluid_force = (0..n).map(|k| DVec2::new(1e-7 * (k % 13) as f64, -3e-8)).collect();
                s.fluid_torque = (0..n).map(|k| 1e-12 * (k % 7) as f64).collect();
            }
            let mut pairs = PairList::default();
            crate::dem::neighbour::rebuild(&mut s, &mut pairs, &p, dt);
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let (split, fused) = pool.install(|| {
                pair_kernel(&mut s, &mut pairs, &p, dt);
                let mut a = s.clone();
                sum_pair_forces_kernel(&mut a, &pairs);
                let wall = wall_kernel(&mut a, &p, dt);
                let kick = if then == Then::Stop { KickOutcome::default() } else { kick_kernel(&mut a, &p, dt) };
                let reach = (then == Then::KickAndDrift).then(|| kick_drift_kernel(&mut a, &p, dt));
                let mut b = s.clone();
                if threads == 3 && !fluid {
                    // Ranges moved off the equal-pair cut, as `par::Layout`'s
                    // passes move them, kept for this list so that the pass runs on them.
                    let end = s.wall_reach_end.unwrap_or(usize::MAX).min(n);
                    let work = SecondSums::of(&pairs, n).work_before();
                    let layout = piece_layout(n, GRAIN_CHUNK, GRAIN_CHUNK / 4, end, work, &[0, -600, 400]);
                    assert!(layout.moved()[1] != 0 && layout.moved()[2] != 0, "{:?}", layout.moved());
                    FUSED_LAYOUT.set(LayoutCache::holding(&pairs.parts().first, pairs.builds, n, end, layout));
                }
                let out = forces_and_kick_kernel(&mut b, &pairs, &p, dt, then);
                ((a, FusedOutcome { wall, kick, reach_frac2: reach }), (b, out))
            });
            let what = format!("{law:?}, fluid {fluid}, {threads} threads, {then:?}");
            if !fluid && threads > 1 {
                // The pass's pieces: quarter chunks at each range's end, above the wall's grains.
                let (end, work) = (s.wall_reach_end.expect("built"), SecondSums::of(&pairs, n).work_before());
                let starts = pool.install(|| piece_layout(n, GRAIN_CHUNK, GRAIN_CHUNK / 4, end, work, &[])).starts;
                assert!(starts.windows(2).any(|w| w[1] - w[0] < GRAIN_CHUNK), "{what}: {starts:?}");
                assert!(end > 0 && starts.iter().all(|&g| g >= end || g % GRAIN_CHUNK == 0), "{what}: {starts:?}");
            }
            let ((a, split), (b, fused)) = (split, fused);
            assert!(split.wall.0 > 10, "{what}: the bed should lie on the wall ({} contacts)", split.wall.0);
            assert_eq!((split.wall.0, split.wall.1.to_bits()), (fused.wall.0, fused.wall.1.to_bits()), "{what}");
            assert_eq!(bits(&[split.wall.2]), bits(&[fused.wall.2]), "{what}: wall force");
            assert_eq!(split.kick.non_finite, fused.kick.non_finite, "{what}");
            assert_eq!(bits(&[split.kick.fluid_force_n]), bits(&[fused.kick.fluid_force_n]), "{what}: fluid force");
            assert_eq!(split.reach_frac2.map(f64::to_bits), fused.reach_frac2.map(f64::to_bits), "{what}: reach");
            assert_eq!(first_diff(bits(&a.force), bits(&b.force)), None, "{what}: forces differ at this grain");
            assert_eq!(first_diff(fbits(&a.torque), fbits(&b.torque)), None, "{what}: torques");
            assert_eq!(first_diff(bits(&a.vel), bits(&b.vel)), None, "{what}: velocities");
            assert_eq!(first_diff(fbits(&a.omega), fbits(&b.omega)), None, "{what}: spins");
            assert_eq!(first_diff(bits(&a.pos), bits(&b.pos)), None, "{what}: positions");
            assert_eq!(first_diff(fbits(&a.wall_shear), fbits(&b.wall_shear)), None, "{what}: wall histories");
            // What ran: the kick changed velocities, the drift positions.
            assert_eq!(then != Then::Stop, a.vel != s.vel, "{what}: the kick ran exactly when asked");
            assert_eq!(then == Then::KickAndDrift, a.pos != s.pos, "{what}: the drift ran exactly when asked");
            assert!(split.reach_frac2.is_none_or(|r| r > 0.0 && r < 1.0), "{what}: {:?}", split.reach_frac2);
        }
    }

    /// A chunk whose kick left a value not finite is not drifted by the
    /// fused pass: the failure is found and described from the state the
    /// kick left, as without the drift; the other chunks drift.
    #[test]
    fn the_fused_pass_does_not_drift_a_chunk_that_went_non_finite() {
        let dt = TimeSteps::PAPER_PARTICLE_STEP_S;
        let (mut s, p) = crate::test_lattice(40, 40, 1.65e-4, 99);
        let mut pairs = PairList::default();
        crate::dem::neighbour::rebuild(&mut s, &mut pairs, &p, dt);
        crate::dem::contact::pair_kernel(&mut s, &mut pairs, &p, dt);
        let bad = GRAIN_CHUNK + 3; // in the second chunk
        s.fluid_force = vec![DVec2::ZERO; s.len()];
        s.fluid_torque = vec![0.0; s.len()];
        s.fluid_force[bad].x = f64::NAN;
        let before = s.clone();
        let out = forces_and_kick_kernel(&mut s, &pairs, &p, dt, Then::KickAndDrift);
        assert!(out.kick.non_finite);
        assert!(!s.vel[bad].is_finite());
        let chunk = GRAIN_CHUNK..2 * GRAIN_CHUNK;
        assert_eq!(s.pos[chunk.clone()], before.pos[chunk], "the chunk that went non-finite is not drifted");
        assert!(s.pos.iter().all(|x| x.is_finite()));
        assert_ne!(s.pos[..GRAIN_CHUNK], before.pos[..GRAIN_CHUNK], "the others are");
        assert_eq!(crate::dem::check::origin(&s), Some(bad));
    }

    /// The AVX2 half kicks and drift give the scalar code's numbers to the
    /// bit, on a chunk with every case the selects cover: grains leaving
    /// through either side (wrapped), past the top (reflected), fixed grains,
    /// displacements across the seam (minimum image), and an odd count (the
    /// last grain by the scalar code); and a NaN force is found by both.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_half_kicks_and_drift_are_the_scalar_ones_to_the_bit() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: nothing to compare");
            return;
        }
        let (w, h, dt) = (0.01, 0.02, 1e-3);
        let g = DVec2::new(0.3, -9.81);
        let n = 37;
        // A fixed pseudo-random sequence in [0, 1).
        let mut r = crate::test_unit(12345);
        let mut pos: Vec<DVec2> = (0..n).map(|_| DVec2::new(w * r(), h * r())).collect();
        let mut vel: Vec<DVec2> = (0..n).map(|_| DVec2::new(20.0 * r() - 10.0, 20.0 * r() - 10.0)).collect();
        for k in (0..n).step_by(3) {
            vel[k] = DVec2::ZERO; // at rest: the kick's own round-off shows in full
        }
        pos[1].x = w - 1e-6; // leaves through the east side
        vel[1].x = 1.0;
        pos[2].x = 1e-6; // and the west
        vel[2].x = -1.0;
        pos[3].y = h - 1e-4; // past the top
        vel[3].y = 3.0;
        let omega: Vec<f64> = (0..n).map(|_| 100.0 * r() - 50.0).collect();
        let force: Vec<DVec2> = (0..n).map(|_| DVec2::new(1e-5 * (r() - 0.5), 1e-5 * (r() - 0.5))).collect();
        let torque: Vec<f64> = (0..n).map(|_| 1e-9 * (r() - 0.5)).collect();
        let inv_inertia: Vec<f64> = (0..n).map(|_| 1e12 * (1.0 + r())).collect();
        let radius: Vec<f64> = (0..n).map(|_| 1e-4 * (1.0 + r())).collect();
        let mut inv_mass: Vec<f64> = (0..n).map(|_| 1e7 * (1.0 + r())).collect();
        inv_mass[4] = 0.0; // fixed
        inv_mass[n - 1] = 0.0; // fixed, and the odd one out
        let inv_reach2: Vec<f64> = (0..n).map(|_| 1e8 * (1.0 + r())).collect();
        let mut pos_at_build: Vec<DVec2> = pos.iter().map(|p| *p + DVec2::new(1e-5 * r(), -1e-5 * r())).collect();
        pos_at_build[5].x = w - pos_at_build[5].x; // across the seam
        let c = DriftChunk {
            force: &force,
            torque: &torque,
            inv_inertia: &inv_inertia,
            radius: &radius,
            pos_at_build: &pos_at_build,
            inv_mass: &inv_mass,
            inv_reach2: &inv_reach2,
        };
        let bits = |v: &[DVec2]| v.iter().map(|p| (p.x.to_bits(), p.y.to_bits())).collect::<Vec<_>>();
        let fbits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let (mut p1, mut v1, mut o1) = (pos.clone(), vel.clone(), omega.clone());
        let (mut p2, mut v2, mut o2) = (pos.clone(), vel.clone(), omega.clone());
        let step = DriftStep { w, h, dt, g, half: 0.5 * dt };
        let m1 = kick_drift_chunk(&mut p1, &mut v1, &mut o1, &c, &step);
        // SAFETY: the CPU has AVX2 (checked above).
        let m2 = unsafe { avx2::kick_drift_chunk(&mut p2, &mut v2, &mut o2, &c, &step) };
        assert_eq!(m1.to_bits(), m2.to_bits(), "{m1} vs {m2}");
        assert_eq!(bits(&p1), bits(&p2));
        assert_eq!(bits(&v1), bits(&v2));
        assert_eq!(fbits(&o1), fbits(&o2));
        // The cases happened: wrapped both ways, reflected, fixed left alone.
        assert!(p1[1].x < 0.5 * w && p1[2].x > 0.5 * w && v1[3].y < 0.0, "{:?} {:?} {:?}", p1[1], p1[2], v1[3]);
        assert_eq!((p1[4], v1[4], o1[4]), (pos[4], vel[4], omega[4]));
        // The second half kick, and a NaN force found by both.
        for nan_at in [None, Some(6), Some(n - 2)] {
            let mut f = force.clone();
            if let Some(k) = nan_at {
                f[k].y = f64::NAN;
            }
            let (mut v1, mut o1, mut v2, mut o2) = (vel.clone(), omega.clone(), vel.clone(), omega.clone());
            let b1 = kick_chunk(&mut v1, &mut o1, &f, &torque, &inv_mass, &inv_inertia, g, 0.5 * dt);
            // SAFETY: the CPU has AVX2 (checked above).
            let b2 = unsafe { avx2::kick_chunk(&mut v2, &mut o2, &f, &torque, &inv_mass, &inv_inertia, g, 0.5 * dt) };
            assert_eq!((b1, b2), (nan_at.is_some(), nan_at.is_some()));
            assert_eq!(bits(&v1), bits(&v2), "NaN at {nan_at:?}");
            assert_eq!(fbits(&o1), fbits(&o2));
        }
        // A NaN torque, in either lane of a pair of grains: the spins' probe finds it.
        for k in [8, 9] {
            let mut t = torque.clone();
            t[k] = f64::NAN;
            let (mut v1, mut o1, mut v2, mut o2) = (vel.clone(), omega.clone(), vel.clone(), omega.clone());
            let b1 = kick_chunk(&mut v1, &mut o1, &force, &t, &inv_mass, &inv_inertia, g, 0.5 * dt);
            // SAFETY: the CPU has AVX2 (checked above).
            let b2 = unsafe { avx2::kick_chunk(&mut v2, &mut o2, &force, &t, &inv_mass, &inv_inertia, g, 0.5 * dt) };
            assert_eq!((b1, b2), (true, true), "NaN torque at {k}");
            assert_eq!(bits(&v1), bits(&v2));
            assert_eq!(fbits(&o1), fbits(&o2));
        }
    }
}
