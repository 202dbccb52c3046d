//! Contact laws and the pair and wall kernels that run them: the linear
//! spring-dashpot of Kang & Liu (2009), Eqs. (16)-(17), and Hertz-Mindlin.
//! The bottom wall is a grain of infinite mass and diameter at rest (Sec. 3:
//! effective mass m_p, R_wall = 0; effective radius r for Hertz).
//!
//! A law is a [`ContactModel`]: its force from a contact's geometry,
//! relative velocity and history. The kernels are generic over it (one copy
//! compiled per law, no dispatch in the loop); [`pair_kernel`] and
//! [`wall_kernel`] pick the scene's law once per call. Time-step limits,
//! contact durations and restitutions, which `check` reports, are computed
//! where the scene is validated (`saltecs::scenario`).
//!
//! Sign conventions: `n` is the unit vector from grain i to grain j (for the
//! wall, from the grain down into the wall), `t = (-n_y, n_x)`. The relative
//! contact velocity is `v_ij = v_i - v_j + omega_i x R_i - omega_j x R_j` with
//! `R_i = r_i n`, `R_j = -r_j n`, so along t it is
//! `v_t = (v_i - v_j).t + omega_i r_i + omega_j r_j`. The tangential force on i
//! along t is `ft`; the torque it puts on both grains is `r ft` (the same sign).

use bevy_ecs::prelude::*;
use glam::DVec2;
use saltecs_components::*;

use crate::dem::integrate::GRAIN_CHUNK;
use crate::par::{LayoutCache, SharedSlice, owned_pieces, owned_pieces_weighted, piece_layout};

/// Pairs per pass of the pair kernel (its scratch arrays' length).
pub const PAIR_CHUNK: usize = 512;

/// Grains per piece of the pair kernel (`par::owned_pieces`): on the peer's beds about 600
/// listed pairs, a few dozen pieces a step for the threads to balance.
const KERNEL_GRAINS: usize = 256;

/// How many listed pairs ahead the touch test asks for the lines of the
/// second grain's position, radius, velocity and spin (`par::Lever::Prefetch`).
/// A bed larger than a core's L2 gathers its second grains from the row of
/// cells above (at 1e6 grains, 18.75 m wide, ~56 000 grains on), a stream
/// the CPU's own prefetchers did not follow through the indexed loads (the
/// contact phase took 1.8x as long a grain at 1e6 grains as at 8e3, while
/// the machine streams 35 GB/s, far above what the phase moved). Any
/// distance from 16 to 64 pairs gave the same within noise (in process,
/// alternating gas steps); 64 pairs is ~130 ns of the touch test.
pub(crate) const PREFETCH_PAIRS: usize = 64;

/// How many grains ahead the sums by second grain ask for the lines of the
/// grain's first and last pair record (`par::Lever::Prefetch`): those pairs'
/// first grains sit a row of cells below.
pub(crate) const PREFETCH_GRAINS: usize = 32;

/// The smallest store that prefetches (`par::Lever::Prefetch`): below it
/// the gathered arrays (48 B a grain, 768 KiB here) stay in a core's L2, and
/// the hints only cost their instructions (2% of the contact phase at 8e3
/// grains, alternating gas steps; 1.26x less time with them at 1e5 grains,
/// which sit in the L3, and 1.23x at 1e6).
pub(crate) const PREFETCH_FROM_GRAINS: usize = 1 << 14;

/// Whether a pass over a store of `grains` prefetches.
#[inline]
fn prefetches(grains: usize) -> bool {
    grains >= PREFETCH_FROM_GRAINS && crate::par::Lever::Prefetch.is_on()
}

/// Asks for the cache line holding `*p` (a hint: it reads nothing, and
/// cannot fault).
#[inline(always)]
fn prefetch<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch only hints; any address is allowed.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p as *const i8)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Result of one contact evaluation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactForce {
    /// Repulsive normal force magnitude `k delta + eta v_n` [N] (Eq. 16; may turn
    /// slightly negative, i.e. attractive, as the grains separate: the law as written).
    pub fn_n: f64,
    /// Tangential force along t [N] (Eq. 17, capped at `mu |fn|`).
    pub ft_n: f64,
    /// Updated tangential spring displacement [m].
    pub shear_m: f64,
}

/// One contact: overlap `delta` [m], normal and tangential relative velocity
/// `vn`, `vt` [m/s], stored spring displacement `shear` [m]. When the Coulomb
/// limit is reached the force is capped and the stored displacement is brought
/// back onto the limit (`-k xi - eta_t vt = ft`), as LAMMPS's
/// `gran/hooke/history` does; otherwise the spring would keep loading while
/// the grains slide.
///
/// ```
/// use saltecs_components::DemParams;
/// use saltecs_systems::contact::contact_law;
/// let p = DemParams::paper(0.1, 0.1);
/// // 1 um overlap, sliding fast: the tangential force sits on the Coulomb limit.
/// let c = contact_law(&p, 2e-6, 1e-6, 0.0, 1.0, 0.0);
/// assert!((c.fn_n - 1.5e-3).abs() < 1e-12);
/// assert!((c.ft_n + 0.4 * 1.5e-3).abs() < 1e-12);
/// ```
#[inline(always)]
pub fn contact_law(p: &DemParams, dt_s: f64, delta: f64, vn: f64, vt: f64, shear: f64) -> ContactForce {
    let fn_n = p.k_n_m * delta + p.eta_n_s_m * vn;
    let shear = shear + vt * dt_s;
    let trial = -p.k_n_m * shear - p.eta_t_n_s_m * vt;
    // The capped shear multiplies by 1/k (hoisted out of the pair loop): the
    // division, now done for every contact, was a third of the law's time.
    let (ft_n, shear_m) = coulomb_cap(trial, p.mu * fn_n.abs(), shear, p.eta_t_n_s_m * vt, 1.0 / p.k_n_m);
    ContactForce { fn_n, ft_n, shear_m }
}

/// Coulomb's cap on a tangential trial force `trial` [N] at `limit` =
/// mu |f_n| [N]: the force, and the stored displacement [m] (`shear`, or,
/// when the contact slides, brought back onto the limit: `-k xi - eta_t vt
/// = ft`, with `eta_t_vt` = eta_t vt [N] and `inv_k` = 1/k [m/N]). Both
/// outcomes computed and one selected: whether a contact slides is hard to
/// predict in a sheared bed, and a select costs less than a miss.
#[inline(always)]
fn coulomb_cap(trial: f64, limit: f64, shear: f64, eta_t_vt: f64, inv_k: f64) -> (f64, f64) {
    let capped = limit.copysign(trial);
    let capped_shear = -(capped + eta_t_vt) * inv_k;
    let slides = trial.abs() > limit;
    (if slides { capped } else { trial }, if slides { capped_shear } else { shear })
}

/// A contact law, as the kernels see it. Both laws here keep one scalar of
/// history per pair and per wall contact, the tangential spring's
/// displacement [m] (the pair list's `shear`, the store's `wall_shear`); a
/// law that needs more would widen those arrays.
pub trait ContactModel: Copy + Send + Sync {
    /// Scalars of history per pair contact and per wall contact; the kernels
    /// refuse, when compiled, a law that asks for more than they store.
    const HISTORY: usize;
    /// Whether [`ContactModel::pair`] reads the grains' radii and masses (the
    /// pair kernel gathers them only then).
    const READS_SIZES: bool;
    /// A pair contact: radii [m] and masses [kg] of the two grains, overlap
    /// `delta` [m], normal and tangential relative velocity `vn`, `vt` [m/s]
    /// (`vn > 0` approaching), stored tangential displacement `shear` [m].
    #[allow(clippy::too_many_arguments)]
    fn pair(
        &self,
        p: &DemParams,
        dt_s: f64,
        ra: f64,
        rb: f64,
        ma: f64,
        mb: f64,
        delta: f64,
        vn: f64,
        vt: f64,
        shear: f64,
    ) -> ContactForce;
    /// A grain of radius `r` and mass `m` on the wall, as [`ContactModel::pair`].
    #[allow(clippy::too_many_arguments)]
    fn wall(&self, p: &DemParams, dt_s: f64, r: f64, m: f64, delta: f64, vn: f64, vt: f64, shear: f64) -> ContactForce;
}

/// The linear spring-dashpot, [`contact_law`]: neither radius nor mass enters.
#[derive(Clone, Copy, Debug)]
pub struct Linear;

impl ContactModel for Linear {
    const HISTORY: usize = 1;
    const READS_SIZES: bool = false;
    #[inline(always)]
    fn pair(
        &self,
        p: &DemParams,
        dt_s: f64,
        _: f64,
        _: f64,
        _: f64,
        _: f64,
        delta: f64,
        vn: f64,
        vt: f64,
        shear: f64,
    ) -> ContactForce {
        contact_law(p, dt_s, delta, vn, vt, shear)
    }
    #[inline(always)]
    fn wall(&self, p: &DemParams, dt_s: f64, _: f64, _: f64, delta: f64, vn: f64, vt: f64, shear: f64) -> ContactForce {
        contact_law(p, dt_s, delta, vn, vt, shear)
    }
}

impl ContactModel for HertzMindlin {
    const HISTORY: usize = 1;
    const READS_SIZES: bool = true;
    #[inline(always)]
    fn pair(
        &self,
        p: &DemParams,
        dt_s: f64,
        ra: f64,
        rb: f64,
        ma: f64,
        mb: f64,
        delta: f64,
        vn: f64,
        vt: f64,
        shear: f64,
    ) -> ContactForce {
        hertz_mindlin_law(self, p, dt_s, ra * rb / (ra + rb), ma * mb / (ma + mb), delta, vn, vt, shear)
    }
    #[inline(always)]
    fn wall(&self, p: &DemParams, dt_s: f64, r: f64, m: f64, delta: f64, vn: f64, vt: f64, shear: f64) -> ContactForce {
        hertz_mindlin_law(self, p, dt_s, r, m, delta, vn, vt, shear)
    }
}

/// Hertz-Mindlin for effective radius `r_eff` [m] and mass `m_eff` [kg]:
/// normal force `k_n delta + eta_n vn` with `k_n = (4/3) E* sqrt(R* delta)`
/// and Tsuji's dashpot `eta_n = alpha sqrt(m* (4/3) E* sqrt(R*)) delta^(1/4)`;
/// tangential `-k_t xi - eta_t vt` with Mindlin's `k_t = 8 G* sqrt(R* delta)`
/// and the same alpha, capped at `mu |fn|` with the displacement brought back
/// onto the limit as in [`contact_law`]. The stiffness follows the overlap
/// without rescaling the stored displacement (LAMMPS's `mindlin`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn hertz_mindlin_law(
    h: &HertzMindlin,
    p: &DemParams,
    dt_s: f64,
    r_eff: f64,
    m_eff: f64,
    delta: f64,
    vn: f64,
    vt: f64,
    shear: f64,
) -> ContactForce {
    let root_r = r_eff.sqrt();
    let root_delta = delta.sqrt();
    let quarter = root_delta.sqrt(); // delta^(1/4)
    let (kn_hat, kt_hat) = (h.normal_pa * root_r, h.tangential_pa * root_r);
    let (kn, kt) = (kn_hat * root_delta, kt_hat * root_delta);
    let eta_n = h.alpha * (m_eff * kn_hat).sqrt() * quarter;
    let eta_t = h.alpha * (m_eff * kt_hat).sqrt() * quarter;
    let fn_n = kn * delta + eta_n * vn;
    let shear = shear + vt * dt_s;
    let trial = -kt * shear - eta_t * vt;
    let (ft_n, shear_m) = coulomb_cap(trial, p.mu * fn_n.abs(), shear, eta_t * vt, 1.0 / kt);
    ContactForce { fn_n, ft_n, shear_m }
}

/// Restitution of a Hertz contact with Tsuji's dashpot of coefficient
/// `alpha`, the same at every impact speed and effective mass: the contact
/// `x'' = -x^(3/2) - alpha x^(1/4) x'` (units in which m* = k = v0 = 1)
/// integrated with fourth-order Runge-Kutta until the overlap closes;
/// returns the rebound speed and the contact's duration in those units (0
/// and infinity when it never closes: the grains stick).
pub fn hertz_rebound(alpha: f64) -> (f64, f64) {
    let f = |x: f64, v: f64| {
        let x = x.max(0.0);
        -x * x.sqrt() - alpha * x.sqrt().sqrt() * v
    };
    let h = 1e-4;
    let (mut x, mut v, mut t) = (0.0f64, 1.0f64, 0.0f64);
    while t < 100.0 {
        let (k1x, k1v) = (v, f(x, v));
        let (k2x, k2v) = (v + 0.5 * h * k1v, f(x + 0.5 * h * k1x, v + 0.5 * h * k1v));
        let (k3x, k3v) = (v + 0.5 * h * k2v, f(x + 0.5 * h * k2x, v + 0.5 * h * k2v));
        let (k4x, k4v) = (v + h * k3v, f(x + h * k3x, v + h * k3v));
        let (nx, nv) =
            (x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x), v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v));
        if nx <= 0.0 && t > 0.0 {
            // The closing instant by linear interpolation inside the step.
            let s = x / (x - nx);
            return (-(v + s * (nv - v)), t + s * h);
        }
        (x, v, t) = (nx, nv, t + h);
    }
    (0.0, f64::INFINITY)
}

/// Tsuji's alpha for a target restitution `e` in (0, 1], by bisection on
/// [`hertz_rebound`] (the restitution falls as alpha grows); `None` when no
/// alpha up to 10 damps the contact that much (the grains would stick).
pub fn tsuji_alpha(e: f64) -> Option<f64> {
    if e >= 1.0 {
        return Some(0.0);
    }
    let (mut lo, mut hi) = (0.0f64, 10.0f64);
    if hertz_rebound(hi).0 > e {
        return None;
    }
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if hertz_rebound(mid).0 > e { lo = mid } else { hi = mid }
    }
    Some(0.5 * (lo + hi))
}

/// Duration of an undamped Hertz contact [s] (Johnson 1985, Sec. 11.4):
/// `2.9432 delta_max / v` with the deepest overlap
/// `delta_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5)`, for normal impact
/// speed `v` [m/s], effective mass `m_eff` [kg], radius `r_eff` [m] and
/// `normal_pa` = (4/3) E* [Pa].
pub fn hertz_contact_time_s(normal_pa: f64, r_eff: f64, m_eff: f64, v: f64) -> f64 {
    let e_star = 0.75 * normal_pa;
    let delta_max = (15.0 * m_eff * v * v / (16.0 * e_star * r_eff.sqrt())).powf(0.4);
    2.9432 * delta_max / v
}

/// Evaluates every pair of the list with the scene's law, [`pair_kernel_with`].
pub fn pair_kernel(store: &mut GrainStore, pairs: &mut PairList, p: &DemParams, dt_s: f64) -> (u64, f64) {
    match p.law {
        ContactLaw::Linear => pair_kernel_with(store, pairs, p, dt_s, Linear),
        ContactLaw::HertzMindlin(h) => pair_kernel_with(store, pairs, p, dt_s, h),
    }
}

/// The pair kernel's scratch, one per thread, made once: a chunk's touching
/// pairs in lanes (structure of arrays). The law then runs as a loop over
/// contiguous arrays that LLVM vectorises (the square root and the divide of
/// two contacts in one instruction, and the contacts' chains side by side),
/// instead of a chain of indirect loads, root, divide and law per contact:
/// that chain was three quarters of the kernel (perf, settled bed). The
/// arithmetic of each contact is the same, operation for operation, so the
/// forces are the same to the bit. Slot q below a chunk's count holds its
/// q-th touching pair; slots above are stale and never read.
struct Lanes {
    /// The pair's index in its chunk.
    pair: [u16; PAIR_CHUNK],
    /// Separation `x_j - x_i` [m] (x by minimum image).
    sep_x: [f64; PAIR_CHUNK],
    sep_y: [f64; PAIR_CHUNK],
    /// `r_i + r_j` [m].
    reach: [f64; PAIR_CHUNK],
    /// `v_i - v_j` [m/s].
    dv_x: [f64; PAIR_CHUNK],
    dv_y: [f64; PAIR_CHUNK],
    /// `omega_i r_i` and `omega_j r_j` [m/s].
    spin_i: [f64; PAIR_CHUNK],
    spin_j: [f64; PAIR_CHUNK],
    /// Stored tangential displacement [m].
    history: [f64; PAIR_CHUNK],
    /// Radii [m] and masses [kg], filled only for laws that read them.
    r_i: [f64; PAIR_CHUNK],
    r_j: [f64; PAIR_CHUNK],
    m_i: [f64; PAIR_CHUNK],
    m_j: [f64; PAIR_CHUNK],
    /// The law's results: force on i [N], its tangential part [N], the new
    /// displacement [m], the overlap [m].
    fx: [f64; PAIR_CHUNK],
    fy: [f64; PAIR_CHUNK],
    ft: [f64; PAIR_CHUNK],
    shear: [f64; PAIR_CHUNK],
    delta: [f64; PAIR_CHUNK],
}

/// The grain arrays the pair kernel gathers from, by grain.
#[derive(Clone, Copy)]
struct Grains<'a> {
    pos: &'a [DVec2],
    vel: &'a [DVec2],
    omega: &'a [f64],
    radius: &'a [f64],
}

impl Grains<'_> {
    /// Asks for grain `k`'s line of every array.
    #[inline(always)]
    fn prefetch(self, k: usize) {
        prefetch(self.pos.as_ptr().wrapping_add(k));
        prefetch(self.radius.as_ptr().wrapping_add(k));
        prefetch(self.vel.as_ptr().wrapping_add(k));
        prefetch(self.omega.as_ptr().wrapping_add(k));
    }
}

thread_local! {
    static LANES: std::cell::RefCell<Box<Lanes>> = std::cell::RefCell::new(Lanes::boxed());
    /// The pair kernel's last piece layout, on the thread that led it.
    static KERNEL_LAYOUT: std::cell::RefCell<LayoutCache> = std::cell::RefCell::default();
}

impl Lanes {
    fn boxed() -> Box<Lanes> {
        let z = [0.0; PAIR_CHUNK];
        Box::new(Lanes {
            pair: [0; PAIR_CHUNK],
            sep_x: z,
            sep_y: z,
            reach: z,
            dv_x: z,
            dv_y: z,
            spin_i: z,
            spin_j: z,
            history: z,
            r_i: z,
            r_j: z,
            m_i: z,
            m_j: z,
            fx: z,
            fy: z,
            ft: z,
            shear: z,
            delta: z,
        })
    }

    /// A chunk's listed pairs (`ii`, `jj`, at most PAIR_CHUNK) into the
    /// lanes. First which pairs touch, compacted without a branch (whether a
    /// listed pair touches is close to random in a bed, and a mispredicted
    /// branch per pair cost more than the law): every pair is written to slot
    /// m, and m counts it if it touches. Then the touching ones' velocities
    /// (on the agitated bed one listed pair in eight touches: gathering them
    /// for every listed pair made the kernel slower). Clears every pair's
    /// force and history (a pair apart has none). Returns the count.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn gather<L: ContactModel>(
        &mut self,
        vectors: bool,
        ii: &[u32],
        jj: &[u32],
        shear: &mut [f64],
        force: &mut [PairForce],
        grains: Grains,
        mass: &[f64],
        ahead: &[u32],
        w: f64,
    ) -> usize {
        let np = ii.len().min(PAIR_CHUNK);
        let (ii, jj, shear, force) = (&ii[..np], &jj[..np], &mut shear[..np], &mut force[..np]);
        let m = self.touching(vectors, ii, jj, shear, force, grains, ahead, w);
        let Grains { vel, omega, radius, .. } = grains;
        for q in 0..m.min(PAIR_CHUNK) {
            let l = self.pair[q] as usize;
            // SAFETY: the slots below m hold pair indices l < np (written
            // above), and `ii` and `jj` hold at least np entries.
            let (a, b) = unsafe { (*ii.get_unchecked(l) as usize, *jj.get_unchecked(l) as usize) };
            // SAFETY: as above.
            let (ra, rb, va, vb, wa, wb) = unsafe {
                (
                    *radius.get_unchecked(a),
                    *radius.get_unchecked(b),
                    *vel.get_unchecked(a),
                    *vel.get_unchecked(b),
                    *omega.get_unchecked(a),
                    *omega.get_unchecked(b),
                )
            };
            let dv = va - vb;
            (self.dv_x[q], self.dv_y[q], self.spin_i[q], self.spin_j[q]) = (dv.x, dv.y, wa * ra, wb * rb);
            if L::READS_SIZES {
                // SAFETY: as above.
                let (ma, mb) = unsafe { (*mass.get_unchecked(a), *mass.get_unchecked(b)) };
                (self.r_i[q], self.r_j[q], self.m_i[q], self.m_j[q]) = (ra, rb, ma, mb);
            }
        }
        m
    }

    /// [`Lanes::gather`]'s touch test: each pair's separation, sum of radii
    /// and history written to slot m, and m counted up if it touches; its
    /// force and history cleared. Returns the touching pairs' count. `ahead`
    /// holds the second grains of the pairs [`PREFETCH_PAIRS`] on, whose
    /// lines it asks for (empty: none). With
    /// `vectors` ([`touch_in_vectors`]) the whole groups of eight pairs go
    /// through AVX-512 (the same operations, so the same lanes), the rest one
    /// by one; one pair at a time (its loads, compare and stores), this loop
    /// and the velocities' gather were over half of a settled-bed particle
    /// step on one thread (perf).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn touching(
        &mut self,
        vectors: bool,
        ii: &[u32],
        jj: &[u32],
        shear: &mut [f64],
        force: &mut [PairForce],
        grains: Grains,
        ahead: &[u32],
        w: f64,
    ) -> usize {
        let np = ii.len().min(jj.len()).min(shear.len()).min(force.len()).min(PAIR_CHUNK);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `vectors` only where the CPU has the features and the
        // store's indices fit the gathers' i32 offsets (`touch_in_vectors`);
        // the callers' lists index `pos` and `radius` (the pair kernel's invariant).
        let (l0, mut m) =
            if vectors { unsafe { avx512::touching(self, ii, jj, shear, force, grains, ahead, w) } } else { (0, 0) };
        #[cfg(not(target_arch = "x86_64"))]
        let (l0, mut m) = {
            let _ = vectors;
            (0, 0)
        };
        let Grains { pos, radius, .. } = grains;
        // In groups of eight, the hints at each group's start: a check a
        // pair was ~4% of the particle step's instructions where the store
        // is too small to prefetch (callgrind).
        for g in (l0..np).step_by(8) {
            if g + 7 < ahead.len() {
                grains.prefetch(ahead[g] as usize);
                grains.prefetch(ahead[g + 7] as usize);
            }
            for l in g..(g + 8).min(np) {
                let (a, b) = (ii[l] as usize, jj[l] as usize);
                // SAFETY: a, b < the store's length: the list's invariant, checked
                // against this store by the caller.
                let (pa, pb, ra, rb) = unsafe {
                    (*pos.get_unchecked(a), *pos.get_unchecked(b), *radius.get_unchecked(a), *radius.get_unchecked(b))
                };
                let mut d = pb - pa;
                d.x = crate::min_image_x(d.x, w);
                let rs = ra + rb;
                // SAFETY: m <= l < np <= PAIR_CHUNK.
                unsafe {
                    *self.pair.get_unchecked_mut(m) = l as u16;
                    *self.sep_x.get_unchecked_mut(m) = d.x;
                    *self.sep_y.get_unchecked_mut(m) = d.y;
                    *self.reach.get_unchecked_mut(m) = rs;
                    *self.history.get_unchecked_mut(m) = shear[l];
                }
                m += (d.length_squared() < rs * rs) as usize;
                force[l] = PairForce::default();
                shear[l] = 0.0;
            }
        }
        m
    }

    /// The law on the first `m` lanes: geometry, relative velocity, force.
    /// No loads but the lanes' and no stores but theirs, so it vectorises.
    #[inline(always)]
    fn law<L: ContactModel>(&mut self, law: &L, p: &DemParams, dt_s: f64, m: usize) {
        let m = m.min(PAIR_CHUNK);
        let (sx, sy, reach, dvx, dvy) =
            (&self.sep_x[..m], &self.sep_y[..m], &self.reach[..m], &self.dv_x[..m], &self.dv_y[..m]);
        let (wi, wj, hist) = (&self.spin_i[..m], &self.spin_j[..m], &self.history[..m]);
        let (ri, rj, mi, mj) = (&self.r_i[..m], &self.r_j[..m], &self.m_i[..m], &self.m_j[..m]);
        let (fx, fy, ft) = (&mut self.fx[..m], &mut self.fy[..m], &mut self.ft[..m]);
        let (sh, dl) = (&mut self.shear[..m], &mut self.delta[..m]);
        for q in 0..m {
            let d = DVec2::new(sx[q], sy[q]);
            let dist = d.length_squared().sqrt();
            let n = d / dist;
            let t = DVec2::new(-n.y, n.x);
            let delta = reach[q] - dist;
            let dv = DVec2::new(dvx[q], dvy[q]);
            let vn = dv.dot(n);
            let vt = dv.dot(t) + wi[q] + wj[q];
            let (ra, rb, ma, mb) = if L::READS_SIZES { (ri[q], rj[q], mi[q], mj[q]) } else { (0.0, 0.0, 0.0, 0.0) };
            let c = law.pair(p, dt_s, ra, rb, ma, mb, delta, vn, vt, hist[q]);
            let f = -c.fn_n * n + c.ft_n * t;
            (fx[q], fy[q], ft[q], sh[q], dl[q]) = (f.x, f.y, c.ft_n, c.shear_m, delta);
        }
    }
}

/// Whether [`Lanes::gather`]'s touch test runs eight pairs at a time in
/// AVX-512 over a store of `grains`: where the CPU has it (checked at run
/// time; std caches the answer), the benchmark's lever is on, and the
/// store's indices fit the gathers' i32 offsets. Asked once a kernel call.
fn touch_in_vectors(grains: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    return grains < 1 << 30 && avx512::available();
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = grains;
        false
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{DVec2, Grains, Lanes, PAIR_CHUNK, PairForce};

    // A `DVec2` is two f64 (x, y); a `PairForce` three, all zero bits when cleared.
    const _: () = assert!(std::mem::size_of::<DVec2>() == 16 && std::mem::offset_of!(DVec2, y) == 8);
    const _: () = assert!(std::mem::size_of::<PairForce>() == 24);

    /// Whether this CPU runs [`touching`], and the benchmark's lever is on.
    #[inline]
    pub(super) fn available() -> bool {
        crate::par::Lever::Avx512.is_on()
            && is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx512vl")
            && is_x86_feature_detected!("avx512bw")
            && is_x86_feature_detected!("popcnt")
    }

    /// [`Lanes::gather`]'s touch test, compaction and clears on the pairs
    /// `0..8k` (k whole groups of eight): per lane the scalar loop's
    /// operations in its order (separation, minimum image in x, the sum of
    /// radii, `d.x d.x + d.y d.y < rs rs`), so the same values. Returns
    /// (8k, touching pairs).
    ///
    /// SAFETY: the CPU has AVX-512 F, VL and BW; every index of `ii` and
    /// `jj` is below `pos.len()` and `radius.len()`, which are below 2^30;
    /// `ii`, `jj`, `shear` and `force` are equally long, at most PAIR_CHUNK.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,avx512vl,avx512bw,popcnt")]
    pub(super) unsafe fn touching(
        lanes: &mut Lanes,
        ii: &[u32],
        jj: &[u32],
        shear: &mut [f64],
        force: &mut [PairForce],
        grains: Grains,
        ahead: &[u32],
        w: f64,
    ) -> (usize, usize) {
        let Grains { pos, radius, .. } = grains;
        let np = ii.len().min(jj.len()).min(shear.len()).min(force.len()).min(PAIR_CHUNK);
        let groups = np / 8;
        let (vw, nw, hw, nhw) =
            (_mm512_set1_pd(w), _mm512_set1_pd(-w), _mm512_set1_pd(0.5 * w), _mm512_set1_pd(-(0.5 * w)));
        let zero = _mm512_setzero_pd();
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let (px, py) = (pos.as_ptr() as *const f64, (pos.as_ptr() as *const f64).wrapping_add(1));
        let mut m = 0usize;
        for g in 0..groups {
            let l = 8 * g;
            // SAFETY: l + 8 <= np, the length of every per-pair slice; the
            // gathers read entries the indices name (the caller's promise);
            // the masked stores write the `count` slots from m, and m + count
            // <= l + 8 <= PAIR_CHUNK.
            unsafe {
                if l + 7 < ahead.len() {
                    // The first and last pair of a later group: their
                    // second grains span the cells the group's pairs reach.
                    for b in [*ahead.get_unchecked(l) as usize, *ahead.get_unchecked(l + 7) as usize] {
                        grains.prefetch(b);
                    }
                }
                let vi = _mm256_loadu_si256(ii.as_ptr().add(l) as *const __m256i);
                let vj = _mm256_loadu_si256(jj.as_ptr().add(l) as *const __m256i);
                let (i2, j2) = (_mm256_slli_epi32::<1>(vi), _mm256_slli_epi32::<1>(vj));
                let (ax, ay) = (_mm512_i32gather_pd::<8>(i2, px), _mm512_i32gather_pd::<8>(i2, py));
                let (bx, by) = (_mm512_i32gather_pd::<8>(j2, px), _mm512_i32gather_pd::<8>(j2, py));
                let ra = _mm512_i32gather_pd::<8>(vi, radius.as_ptr());
                let rb = _mm512_i32gather_pd::<8>(vj, radius.as_ptr());
                let dx = _mm512_sub_pd(bx, ax);
                let dy = _mm512_sub_pd(by, ay);
                // `min_image_x`: dx - (w above w/2, -w below -w/2, else 0).
                let above = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(dx, hw);
                let below = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(dx, nhw);
                let shift = _mm512_mask_mov_pd(_mm512_maskz_mov_pd(below, nw), above, vw);
                let dx = _mm512_sub_pd(dx, shift);
                let rs = _mm512_add_pd(ra, rb);
                let d2 = _mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy));
                let touch = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(d2, _mm512_mul_pd(rs, rs));
                let hist = _mm512_loadu_pd(shear.as_ptr().add(l));
                let count = touch.count_ones() as usize;
                let keep = ((1u32 << count) - 1) as __mmask8;
                let at = |a: &mut [f64; PAIR_CHUNK]| a.as_mut_ptr().add(m);
                _mm512_mask_storeu_pd(at(&mut lanes.sep_x), keep, _mm512_maskz_compress_pd(touch, dx));
                _mm512_mask_storeu_pd(at(&mut lanes.sep_y), keep, _mm512_maskz_compress_pd(touch, dy));
                _mm512_mask_storeu_pd(at(&mut lanes.reach), keep, _mm512_maskz_compress_pd(touch, rs));
                _mm512_mask_storeu_pd(at(&mut lanes.history), keep, _mm512_maskz_compress_pd(touch, hist));
                let pairs = _mm256_add_epi32(_mm256_set1_epi32(l as i32), lane);
                let pairs = _mm256_cvtepi32_epi16(_mm256_maskz_compress_epi32(touch, pairs));
                _mm_mask_storeu_epi16(lanes.pair.as_mut_ptr().add(m) as *mut i16, keep, pairs);
                // Every pair's force and history cleared (a pair apart has none).
                _mm512_storeu_pd(shear.as_mut_ptr().add(l), zero);
                let f = force.as_mut_ptr().add(l) as *mut f64;
                _mm512_storeu_pd(f, zero);
                _mm512_storeu_pd(f.add(8), zero);
                _mm512_storeu_pd(f.add(16), zero);
                m += count;
            }
        }
        (8 * groups, m)
    }
}

/// [`Lanes::law`] in the widest vectors this CPU runs well: eight lanes of
/// AVX-512 where the CPU has it, else four of AVX2 (checked at run time; std
/// caches the answer), else SSE2's two, which every x86-64 has. The build
/// stays generic x86-64. The same operations in the same order in each lane,
/// and no fused multiply-add (Rust contracts none), so all give the same
/// bits. On the 2-vCPU AMD EPYC (Zen 5) VM, AVX-512's lanes made the
/// particle step 4-7% faster than AVX2's (in process, two threads).
#[inline(always)]
fn law_in_lanes<L: ContactModel>(lanes: &mut Lanes, law: &L, p: &DemParams, dt_s: f64, m: usize) {
    #[cfg(target_arch = "x86_64")]
    if crate::par::Lever::Avx512.is_on() && std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the CPU has AVX-512 F (checked just above).
        return unsafe { law_avx512(lanes, law, p, dt_s, m) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { law_avx2(lanes, law, p, dt_s, m) };
    }
    lanes.law(law, p, dt_s, m)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn law_avx512<L: ContactModel>(lanes: &mut Lanes, law: &L, p: &DemParams, dt_s: f64, m: usize) {
    lanes.law(law, p, dt_s, m)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn law_avx2<L: ContactModel>(lanes: &mut Lanes, law: &L, p: &DemParams, dt_s: f64, m: usize) {
    lanes.law(law, p, dt_s, m)
}

/// Evaluates every pair of the list: force on i, tangential force, overlap and
/// updated history per pair. Pairs apart get zero force and lose their
/// history. Also starts each grain's force and torque sum: the forces of the
/// pairs where it is the first grain, added in pair order;
/// [`sum_pair_forces_kernel`] adds the rest. The work is split by grains (a
/// task takes a run of grains and their pairs as first grain), so every
/// write goes to the task's own slots and the result does not depend on how
/// rayon splits the work. Returns (contacts, largest overlap [m]).
pub fn pair_kernel_with<L: ContactModel>(
    store: &mut GrainStore,
    pairs: &mut PairList,
    p: &DemParams,
    dt_s: f64,
    law: L,
) -> (u64, f64) {
    // The pair list keeps one scalar of history per pair (`shear`).
    const { assert!(L::HISTORY == 1, "the pair list stores one history scalar per pair") };
    let w = p.width_m;
    let GrainStore { pos, vel, omega, radius, mass, force: grain_force, torque: grain_torque, .. } = store;
    let builds = pairs.builds;
    let PairStateMut { i, j, first, shear, force } = pairs.state_mut();
    let n = pos.len();
    assert!(vel.len() == n && omega.len() == n && radius.len() == n && mass.len() == n);
    assert!(grain_force.len() == n && grain_torque.len() == n);
    // A `PairList` is well formed by construction (`PairParts::check`): its
    // per-pair arrays are as long as `i`, and the pairs of `first[k]..first[k+1]`
    // have k first and a second grain below `first.len() - 1`. So with this
    // one check every index in the list is a grain of this store, and the hot
    // loop can skip the bounds checks.
    assert!(
        first.len() == n + 1,
        "the pair list is over {} grains, the store has {n}: rebuild it",
        first.len().max(1) - 1
    );
    // The pieces cut to the threads' ranges, smaller at their ends (the
    // kernel's fold is a count and a maximum: the same for any pieces); each
    // piece cuts its grains from the grain arrays and their pairs as first
    // grain from the pair arrays itself.
    let layout = KERNEL_LAYOUT.with_borrow_mut(|kept| {
        kept.get(first, builds, n, 0, |moves| {
            piece_layout(n, KERNEL_GRAINS, END_GRAINS, 0, pair_work_before(first, KERNEL_GRAINS), moves)
        })
    });
    let starts = &layout.starts;
    let vectors = touch_in_vectors(n);
    let prefetch_on = prefetches(n);
    let grains = Grains { pos, vel, omega, radius };
    let (force, shear) = (SharedSlice::new(force), SharedSlice::new(shear));
    let (grain_force, grain_torque) = (SharedSlice::new(grain_force), SharedSlice::new(grain_torque));
    let run = |c: usize| {
        let (g0, g1) = (starts[c], starts[c + 1]);
        let (q0, q1) = (first[g0] as usize, first[g1] as usize);
        // SAFETY: piece c's grains and pairs are its own: the starts
        // increase, `first` does not decrease (the list's invariant), and
        // each piece runs once.
        let (force, shear, gf, gt) = unsafe {
            (force.range(q0, q1), shear.range(q0, q1), grain_force.range(g0, g1), grain_torque.range(g0, g1))
        };
        gf.fill(DVec2::ZERO);
        gt.fill(0.0);
        let gt = &mut gt[..gf.len()];
        let (mut m_all, mut max_ov) = (0u64, 0.0f64);
        LANES.with_borrow_mut(|lanes| {
            for (s, (force, shear)) in force.chunks_mut(PAIR_CHUNK).zip(shear.chunks_mut(PAIR_CHUNK)).enumerate() {
                let (base, np) = (q0 + s * PAIR_CHUNK, force.len());
                let (ii, jj) = (&i[base..base + np], &j[base..base + np]);
                // At most a chunk's pairs touch (bounded here, so that the lanes' indices need no checks).
                // The second grains of the pairs PREFETCH_PAIRS on, to ask for
                // their lines (none without the lever).
                let ahead = if prefetch_on { &j[(base + PREFETCH_PAIRS).min(j.len())..] } else { &[] };
                let m = lanes.gather::<L>(vectors, ii, jj, shear, force, grains, mass, ahead, w).min(PAIR_CHUNK);
                law_in_lanes(lanes, &law, p, dt_s, m);
                for q in 0..m {
                    let (l, f, ft) = (lanes.pair[q] as usize, DVec2::new(lanes.fx[q], lanes.fy[q]), lanes.ft[q]);
                    // SAFETY: the gather wrote slot q < m with a pair index
                    // l < np, the length of `force`, `shear` and `ii` (one
                    // piece of the chunk's pairs each). These checks and the
                    // gather's were 13 of the settled bed's 373 instructions
                    // per particle step (callgrind).
                    let (pf, sh, a) = unsafe {
                        (force.get_unchecked_mut(l), shear.get_unchecked_mut(l), *ii.get_unchecked(l) as usize)
                    };
                    *pf = PairForce { f, ft };
                    *sh = lanes.shear[q];
                    // SAFETY: a is a grain of this piece, g0 <= a < g0 + gf.len()
                    // (`first` agrees with `i`, by the list's invariant), and
                    // gt is as long as gf. Checked, they cost the settled bed
                    // 13 of its 360 instructions per particle step (callgrind,
                    // one thread: 359.9 -> 346.5), more than their compares.
                    let k = a.wrapping_sub(g0);
                    debug_assert!(k < gf.len());
                    unsafe {
                        *gf.get_unchecked_mut(k) += f;
                        *gt.get_unchecked_mut(k) += ft;
                    }
                }
                // Folded pair by pair in the loop above, the largest overlap
                // (a local the closure holds by reference, which the loop's
                // writes through raw pointers might alias) was a load, a
                // max and a store a pair in one chain: about a fifth of the
                // settled bed's one-thread time (perf).
                max_ov = crate::largest(&lanes.delta[..m], max_ov);
                m_all += m as u64;
            }
        });
        (m_all, max_ov)
    };
    // The threads' shares cut by pairs: on the agitated bed the lower half
    // of the grains held 58-65% of them.
    layout.indices(run).into_iter().fold((0, 0.0), |x, y| (x.0 + y.0, x.1.max(y.1)))
}

/// Grains per piece at the end of a thread's range in the pair kernel
/// (`par::piece_layout`): a whole piece, about 9 us on the peer's
/// beds, was most of a phase end's wait.
const END_GRAINS: usize = KERNEL_GRAINS / 4;

/// The work before piece `c` of a pass over a CSR pair table by grain
/// (`offsets`, one more entry than grains) in pieces of `piece` grains: its
/// pairs plus half a pair per grain (each grain's own cost), for
/// [`owned_pieces_weighted`]; counted only up to a multiple of
/// [`GRAIN_CHUNK`] (`par::Lever::AlignCuts`), so that passes in pieces of
/// different sizes over the same table cut the threads' ranges at the same grain.
fn pair_work_before(offsets: &[u32], piece: usize) -> impl Fn(usize) -> u64 + '_ {
    let n = offsets.len() - 1;
    let align = if crate::par::Lever::AlignCuts.is_on() { GRAIN_CHUNK } else { 1 };
    move |c| {
        let g = (c * piece / align * align).min(n);
        offsets[g] as u64 + (g / 2) as u64
    }
}

/// Touching pairs of the list at its last evaluation (force not zero), each
/// counted once over all MPI ranks ([`GrainStore::counts_pair`]; every pair
/// when the bed is not split). A pass over the list: for samples, not steps.
pub fn counted_contacts(store: &GrainStore, pairs: &PairList) -> u64 {
    let p = pairs.parts();
    let touching = |q: usize| p.force[q].f != DVec2::ZERO && store.counts_pair(p.i[q] as usize, p.j[q] as usize);
    (0..p.i.len()).filter(|&q| touching(q)).count() as u64
}

/// Completes the grains' force and torque sums that [`pair_kernel`] started
/// (each grain's pairs as first grain, in pair order): subtracts the forces
/// of its pairs as second grain, in pair order, and turns the summed
/// tangential forces into the torque `r sum(ft)`. A fixed order per grain, so
/// the sum is bit-identical for any thread count.
///
/// One pass over the chunk's pairs adding into each pair's grain, not a loop
/// over grains with a loop over each grain's few pairs: those inner loops
/// ran 0 to 6 times in no pattern, and their mispredicted exits made the sum
/// (both sides, then) a fifth of a one-thread step on the agitated bed
/// (perf), more than the contact law.
pub fn sum_pair_forces_kernel(store: &mut GrainStore, pairs: &PairList) {
    let GrainStore { force, torque, radius, .. } = store;
    let n = force.len();
    assert!(torque.len() == n && radius.len() == n);
    let sums = SecondSums::of(pairs, n);
    let pieces: Vec<_> = force.chunks_mut(GRAIN_CHUNK).zip(torque.chunks_mut(GRAIN_CHUNK)).collect();
    owned_pieces_weighted(pieces, sums.work_before(), |c, (force, torque)| {
        sums.chunk(c * GRAIN_CHUNK, force, torque, radius)
    });
}

/// What [`sum_pair_forces_kernel`] reads of a pair list, for one chunk of
/// grains at a time ([`SecondSums::chunk`]).
pub(crate) struct SecondSums<'a> {
    first: &'a [u32],
    pf: &'a [PairForce],
    second: &'a [u32],
    second_pairs: &'a [u32],
    /// Whether the sums ask for pair records ahead ([`prefetches`]).
    ahead: bool,
}

impl<'a> SecondSums<'a> {
    /// The list's sums over a store of `n` grains.
    pub(crate) fn of(pairs: &'a PairList, n: usize) -> SecondSums<'a> {
        let PairParts { force, second, second_pairs, first, .. } = pairs.parts();
        // The CSR by second grain is well formed by construction
        // (`PairParts::check`): nondecreasing offsets that end at the number of
        // pairs, pair indices inside the list, the pairs of each grain's range
        // having that grain second. So the pass can index unchecked once the
        // list is known to be over this store's grains.
        assert!(
            second.len() == n + 1,
            "the pair list is over {} grains, the store has {n}: rebuild it",
            second.len().max(1) - 1
        );
        // Slices, not the Vecs: the pass's stores could alias a Vec's pointer
        // field as far as LLVM knows, and it reloaded the pointers every pair.
        let ahead = prefetches(n);
        SecondSums { first: &first[..], pf: &force[..], second: &second[..], second_pairs: &second_pairs[..], ahead }
    }

    /// The work before each chunk of [`GRAIN_CHUNK`] grains, for
    /// [`owned_pieces_weighted`]: by pairs as first grain, as the pair
    /// kernel's, so that the two passes' ranges meet at the same grain
    /// (`par::Lever::AlignCuts`; by pairs as second grain without it).
    pub(crate) fn work_before(&self) -> impl Fn(usize) -> u64 + 'a {
        pair_work_before(if crate::par::Lever::AlignCuts.is_on() { self.first } else { self.second }, GRAIN_CHUNK)
    }

    /// The pair-force sums of the grains `base..base + force.len()` (the
    /// chunk's `force` and `torque`; `radius` of every grain): the forces of
    /// their pairs as second grain subtracted, then the torques made `r sum(ft)`.
    #[inline(always)]
    pub(crate) fn chunk(&self, base: usize, force: &mut [DVec2], torque: &mut [f64], radius: &[f64]) {
        let SecondSums { pf, second, second_pairs, ahead: on, .. } = *self;
        let n = force.len();
        let torque = &mut torque[..n];
        let (ends, radius) = (&second[base..=base + n], &radius[base..base + n]);
        // The offsets of the grains PREFETCH_GRAINS on, to ask for their
        // first and last pair records' lines (none without the lever).
        let ahead = if on { &second[(base + PREFETCH_GRAINS).min(second.len())..] } else { &[] };
        // Grain by grain, each sum held in registers over the grain's pairs
        // (in the same order: the same bits). Subtracted pair by pair into
        // the array, a grain's next pair waited on the store of its last
        // (store-to-load forwarding in one chain): 2-3% of the whole
        // one-thread step on the peer's beds and 4% of the two-thread one
        // (in process), for about the same instructions.
        for k in 0..n {
            if k + 1 < ahead.len() && ahead[k] < ahead[k + 1] {
                let (q0, q1) = (ahead[k] as usize, ahead[k + 1] as usize - 1);
                // SAFETY: the offsets index second_pairs (the list's invariant).
                let (p0, p1) = unsafe { (*second_pairs.get_unchecked(q0), *second_pairs.get_unchecked(q1)) };
                prefetch(pf.as_ptr().wrapping_add(p0 as usize));
                prefetch(pf.as_ptr().wrapping_add(p1 as usize));
            }
            let (mut f, mut t) = (force[k], torque[k]);
            for &q in &second_pairs[ends[k] as usize..ends[k + 1] as usize] {
                // SAFETY: q < pf.len() (second_pairs holds pair indices of
                // this list, the pairs of grain base + k as second grain:
                // the list's invariant).
                let p = unsafe { pf.get_unchecked(q as usize) };
                f -= p.f;
                t += p.ft;
            }
            force[k] = f;
            torque[k] = t * radius[k];
        }
    }
}

/// Bottom wall at y = 0: adds the wall force and torque and keeps the wall
/// contact's tangential history per grain (a rough wall's hold on the
/// grains that touch it is `integrate::hold_on_rough_wall`, after it). Returns (wall contacts, largest overlap
/// [m], the summed wall force on the grains [N]); the force is summed per chunk
/// and the chunks in order, the same sum for any thread count.
pub fn wall_kernel(store: &mut GrainStore, p: &DemParams, dt_s: f64) -> (u64, f64, DVec2) {
    match p.law {
        ContactLaw::Linear => wall_kernel_with(store, p, dt_s, Linear),
        ContactLaw::HertzMindlin(h) => wall_kernel_with(store, p, dt_s, h),
    }
}

/// [`wall_kernel`] for one law.
pub fn wall_kernel_with<L: ContactModel>(
    store: &mut GrainStore,
    p: &DemParams,
    dt_s: f64,
    law: L,
) -> (u64, f64, DVec2) {
    // The store keeps one scalar of wall history per grain (`wall_shear`).
    const { assert!(L::HISTORY == 1, "the store keeps one wall history scalar per grain") };
    let GrainStore { pos, vel, omega, radius, mass, force, torque, wall_shear, wall_reach_end, .. } = store;
    // Only the grains that can reach the wall since the last build (the
    // front of the store; the rest have zero history and stay clear of it):
    // on the peer's beds about a tenth of them, where the pass over every
    // grain was 4.5% of a two-thread step. Pieces of the store's chunks, so
    // the sums are the same as over every chunk (the others add nothing).
    let end = wall_reach_end.unwrap_or(usize::MAX).min(force.len());
    let pieces: Vec<_> = force[..end]
        .chunks_mut(GRAIN_CHUNK)
        .zip(torque[..end].chunks_mut(GRAIN_CHUNK))
        .zip(wall_shear[..end].chunks_mut(GRAIN_CHUNK))
        .collect();
    // In parallel over pieces (each writes its own slots); the few pieces of
    // a bed's bottom rows run as a plain loop (`owned_pieces`).
    owned_pieces(pieces, |c, ((force, torque), wall_shear)| {
        let base = c * GRAIN_CHUNK;
        let (pos, vel, omega) = (&pos[base..], &vel[base..], &omega[base..]);
        let grains = WallChunk { pos, vel, omega, radius: &radius[base..], mass: &mass[base..] };
        wall_chunk(&law, p, dt_s, grains, force, torque, wall_shear)
    })
    .into_iter()
    .fold(WallSums::default(), then_wall)
}

/// What the wall pass found: wall contacts, the largest overlap [m], the
/// summed wall force on the grains [N].
pub(crate) type WallSums = (u64, f64, DVec2);

/// The wall sums of the chunks so far, then those of the next chunk (folded
/// in chunk order: the same for any thread count).
pub(crate) fn then_wall(x: WallSums, y: WallSums) -> WallSums {
    (x.0 + y.0, x.1.max(y.1), x.2 + y.2)
}

/// The read-only arrays of the wall pass over one chunk of grains, each
/// starting at the chunk's first grain (the pass reads as many as the chunk holds).
pub(crate) struct WallChunk<'a> {
    pub pos: &'a [DVec2],
    pub vel: &'a [DVec2],
    pub omega: &'a [f64],
    pub radius: &'a [f64],
    pub mass: &'a [f64],
}

/// The bottom wall's contacts of one chunk of grains (`force`, `torque`
/// and `wall_shear` are the chunk's, `g` its read-only arrays): adds the
/// wall force and torque and keeps the wall history ([`wall_kernel`]).
#[inline(always)]
pub(crate) fn wall_chunk<L: ContactModel>(
    law: &L,
    p: &DemParams,
    dt_s: f64,
    g: WallChunk,
    force: &mut [DVec2],
    torque: &mut [f64],
    wall_shear: &mut [f64],
) -> WallSums {
    let n = force.len();
    // Slices of one length: no bounds checks in the loop.
    let (torque, wall_shear) = (&mut torque[..n], &mut wall_shear[..n]);
    let (pos, vel, omega, radius, mass) = (&g.pos[..n], &g.vel[..n], &g.omega[..n], &g.radius[..n], &g.mass[..n]);
    let (mut count, mut max_ov, mut sum) = (0u64, 0.0f64, DVec2::ZERO);
    for k in 0..n {
        let delta = radius[k] - pos[k].y;
        if delta <= 0.0 {
            wall_shear[k] = 0.0;
            continue;
        }
        // n = (0, -1), t = (1, 0); the wall is at rest with R_wall = 0.
        let vn = -vel[k].y;
        let vt = vel[k].x + omega[k] * radius[k];
        let c = law.wall(p, dt_s, radius[k], mass[k], delta, vn, vt, wall_shear[k]);
        wall_shear[k] = c.shear_m;
        let f = DVec2::new(c.ft_n, c.fn_n);
        force[k] += f;
        torque[k] += radius[k] * c.ft_n;
        sum += f;
        count += 1;
        max_ov = max_ov.max(delta);
    }
    (count, max_ov, sum)
}

/// System: pair contacts.
pub fn pair_contacts(
    mut store: ResMut<GrainStore>,
    mut pairs: ResMut<PairList>,
    params: Res<DemParams>,
    steps: Res<TimeSteps>,
    mut stats: ResMut<StepStats>,
) {
    record_pairs(&mut stats, pair_kernel(&mut store, &mut pairs, &params, steps.particle_step_s));
}

/// The pair kernel's (contacts, largest overlap [m]) into the step's
/// statistics (before the wall's).
pub(crate) fn record_pairs(stats: &mut StepStats, (n, ov): (u64, f64)) {
    stats.pair_contacts = n;
    stats.max_overlap_m = ov;
}

/// System: pair forces summed onto grains.
pub fn sum_pair_forces(mut store: ResMut<GrainStore>, pairs: Res<PairList>) {
    sum_pair_forces_kernel(&mut store, &pairs);
}

/// System: the bottom wall; adds its impulse to the [`WallLedger`] when there is one.
pub fn wall_contacts(
    mut store: ResMut<GrainStore>,
    params: Res<DemParams>,
    steps: Res<TimeSteps>,
    mut stats: ResMut<StepStats>,
    ledger: Option<ResMut<WallLedger>>,
) {
    let sums = wall_kernel(&mut store, &params, steps.particle_step_s);
    record_wall(&mut stats, ledger, sums, steps.particle_step_s);
}

/// The wall pass's sums into the step's statistics (after the pair
/// contacts') and its impulse over a particle step `dt` [s] into the ledger.
pub(crate) fn record_wall(stats: &mut StepStats, ledger: Option<ResMut<WallLedger>>, (n, ov, f): WallSums, dt: f64) {
    if let Some(mut ledger) = ledger {
        ledger.impulse_n_s += f * dt;
    }
    stats.wall_contacts = n;
    stats.max_overlap_m = stats.max_overlap_m.max(ov);
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = TimeSteps::PAPER_PARTICLE_STEP_S;

    fn params() -> DemParams {
        DemParams::paper(0.01, 0.01)
    }

    /// The dimensionless Hertz contact without damping: it returns the
    /// impact speed, after Johnson's 2.9432 delta_max with
    /// delta_max = (5/4)^(2/5) from the energy balance.
    #[test]
    fn undamped_hertz_rebound_is_elastic_and_lasts_as_johnson_says() {
        let (e, t) = hertz_rebound(0.0);
        assert!((e - 1.0).abs() < 1e-9, "{e}");
        let johnson = 2.9432 * 1.25f64.powf(0.4);
        assert!((t / johnson - 1.0).abs() < 1e-4, "{t} vs {johnson}");
    }

    /// Tsuji's alpha against the closed form of the damping LAMMPS's
    /// `hertz/material` derives from a restitution (Antypov & Elliott 2011,
    /// EPL 94, 50004: alpha = sqrt(5) |ln e| / sqrt(ln^2 e + pi^2) in this
    /// law's units), which they found accurate to about a percent.
    #[test]
    fn tsuji_alpha_agrees_with_the_closed_form_and_inverts_the_rebound() {
        for e in [0.3, 0.5, 0.7, 0.9, 0.99] {
            let a = tsuji_alpha(e).unwrap();
            let l = f64::ln(e);
            let closed = 5f64.sqrt() * -l / (l * l + std::f64::consts::PI.powi(2)).sqrt();
            assert!((a / closed - 1.0).abs() < 0.02, "e {e}: alpha {a}, closed form {closed}");
            assert!((hertz_rebound(a).0 - e).abs() < 1e-6, "e {e}");
        }
        assert_eq!(tsuji_alpha(1.0), Some(0.0));
    }

    #[test]
    fn hertz_mindlin_force_is_hertz_plus_tsuji_and_capped_by_coulomb() {
        let p = params();
        let h = HertzMindlin { normal_pa: 7e6, tangential_pa: 9e6, alpha: 0.25 };
        let (r, m, delta, vn) = (8.25e-5, 2.5e-8, 1e-6, 0.1);
        let c = hertz_mindlin_law(&h, &p, DT, r, m, delta, vn, 0.0, 0.0);
        let elastic = 7e6 * r.sqrt() * delta.powf(1.5);
        let dashpot = 0.25 * (m * 7e6 * r.sqrt()).sqrt() * delta.powf(0.25) * vn;
        assert!((c.fn_n / (elastic + dashpot) - 1.0).abs() < 1e-12);
        // Sliding fast: on the Coulomb limit, the stored displacement brought back onto it.
        let c = hertz_mindlin_law(&h, &p, DT, r, m, delta, 0.0, 1.0, 0.0);
        assert!((c.ft_n + 0.4 * c.fn_n).abs() < 1e-15 * c.fn_n.abs().max(1.0));
        let kt = 9e6 * (r * delta).sqrt();
        let eta_t = 0.25 * (m * 9e6 * r.sqrt()).sqrt() * delta.powf(0.25);
        assert!((-kt * c.shear_m - eta_t * 1.0 - c.ft_n).abs() < 1e-12 * c.fn_n);
    }

    #[test]
    fn sticking_contact_is_spring_plus_dashpot() {
        let p = params();
        let c = contact_law(&p, DT, 1e-6, 0.01, 1e-3, 1e-7);
        assert_eq!(c.fn_n, 1500.0 * 1e-6 + 0.002 * 0.01);
        let shear = 1e-7 + 1e-3 * 2e-6;
        assert_eq!(c.shear_m, shear);
        assert_eq!(c.ft_n, -1500.0 * shear - 0.002 * 1e-3);
    }

    #[test]
    fn sliding_contact_is_capped_and_the_spring_brought_back_onto_the_limit() {
        let p = params();
        let c = contact_law(&p, DT, 1e-6, 0.0, 0.5, 1e-5);
        let limit = 0.4 * 1500.0 * 1e-6;
        assert!((c.ft_n + limit).abs() < 1e-18, "ft {} vs -{limit}", c.ft_n);
        // The stored spring alone reproduces the capped force with this step's dashpot.
        assert!((-1500.0 * c.shear_m - 0.002 * 0.5 - c.ft_n).abs() < 1e-15);
    }

    #[test]
    fn wall_contact_pushes_up_and_rough_wall_fixes_the_grain() {
        let p = params();
        let mut s =
            GrainStore { vel: vec![DVec2::new(0.1, -0.1)], ..crate::test_store(&[DVec2::new(0.005, 1.6e-4)], 1.65e-4) };
        let (n, ov, sum) = wall_kernel(&mut s, &p, DT);
        assert_eq!(n, 1);
        assert_eq!(sum, s.force[0], "the summed wall force is the one grain's");
        assert!((ov - 5e-6).abs() < 1e-12);
        assert!(s.force[0].y > 0.0 && s.force[0].x < 0.0, "{:?}", s.force[0]);
        // A rough wall: the hold that runs after the wall contacts fixes it.
        assert_eq!(crate::dem::integrate::hold_on_rough_wall_kernel(&mut s), 1);
        assert!(s.is_fixed(0) && s.vel[0] == DVec2::ZERO);
    }

    /// Every grain's force and torque are the contact law summed over the
    /// pairs it touches, also for grains whose pairs lie in another task of
    /// the pair kernel or another chunk of the sum (1200 grains: five kernel
    /// tasks, three sum chunks), for fast grains (whose pairs the build lists
    /// from their side) and across the periodic seam. Brute force over all
    /// pairs, each evaluated with its lower index as first grain; the kernel
    /// may list a pair the other way round, which changes only the order of
    /// two additions in `v_t`, hence the round-off tolerance. The kernel's
    /// largest overlap is the deepest pair's.
    #[test]
    fn grain_forces_are_the_law_summed_over_touching_pairs() {
        let (r, cols, rows) = (1.65e-4, 30usize, 40usize);
        let n = forces_against_brute_force(cols, rows, r, 12345);
        assert!(n < PREFETCH_FROM_GRAINS);
        // More lattices, so that the deepest pair is not always in a piece's last chunk.
        let same_depth = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b;
        for seed in [1, 2, 3, 4] {
            let (mut s, p) = crate::test_lattice(cols, rows, r, seed);
            let w = p.width_m;
            let mut pairs = PairList::default();
            crate::dem::neighbour::rebuild(&mut s, &mut pairs, &p, DT);
            let widest = pair_kernel(&mut s, &mut pairs, &p, DT).1;
            let mut deepest = 0.0f64;
            for a in 0..n {
                for b in a + 1..n {
                    let d = DVec2::new(crate::min_image_x(s.pos[b].x - s.pos[a].x, w), s.pos[b].y - s.pos[a].y);
                    deepest = deepest.max(2.0 * r - d.length());
                }
            }
            assert!(same_depth(widest, deepest), "lattice {seed}: largest overlap {widest}, brute force {deepest}");
        }
    }

    /// The same against brute force on a store large enough that the pair
    /// kernel and the sums by second grain prefetch (`par::Lever::Prefetch`,
    /// on unless a benchmark turns it off): the hints read ahead through the
    /// list's indices across the pieces' and chunks' ends.
    #[test]
    fn grain_forces_on_a_store_that_prefetches_are_the_law_summed_over_touching_pairs() {
        let n = forces_against_brute_force(130, 130, 1.65e-4, 777);
        assert!(n >= PREFETCH_FROM_GRAINS && crate::par::Lever::Prefetch.is_on());
    }

    /// The pair kernel and the pair-force sums on a lattice of `cols` x
    /// `rows` grains of radius `r` against brute force (the test above);
    /// returns the grains.
    fn forces_against_brute_force(cols: usize, rows: usize, r: f64, seed: u64) -> usize {
        let (mut store, p) = crate::test_lattice(cols, rows, r, seed);
        let (n, w, dx) = (store.len(), p.width_m, p.width_m / cols as f64);
        assert!(dx < 2.0 * r && n > 4 * KERNEL_GRAINS && n > 2 * GRAIN_CHUNK);
        let mut pairs = PairList::default();
        crate::dem::neighbour::rebuild(&mut store, &mut pairs, &p, DT);
        let (contacts, widest) = pair_kernel(&mut store, &mut pairs, &p, DT);
        sum_pair_forces_kernel(&mut store, &pairs);

        // Brute force on the (re-sorted) store: a fresh list has no history.
        let s = &store;
        let (mut f, mut tq, mut touching, mut scale) = (vec![DVec2::ZERO; n], vec![0.0; n], 0u64, 0.0f64);
        let mut deepest = 0.0f64;
        for a in 0..n {
            for b in a + 1..n {
                let mut d = s.pos[b] - s.pos[a];
                d.x = crate::min_image_x(d.x, w);
                let dist = d.length();
                if dist >= 2.0 * r {
                    continue;
                }
                touching += 1;
                let (nn, delta, dv) = (d / dist, 2.0 * r - dist, s.vel[a] - s.vel[b]);
                deepest = deepest.max(delta);
                let t = DVec2::new(-nn.y, nn.x);
                let c = contact_law(&p, DT, delta, dv.dot(nn), dv.dot(t) + s.omega[a] * r + s.omega[b] * r, 0.0);
                let fa = -c.fn_n * nn + c.ft_n * t;
                (f[a], f[b]) = (f[a] + fa, f[b] - fa);
                (tq[a], tq[b]) = (tq[a] + c.ft_n, tq[b] + c.ft_n);
                scale = scale.max(fa.length());
            }
        }
        assert!(touching > 2 * n as u64, "the lattice should be mostly in contact: {touching} pairs");
        assert_eq!(contacts, touching);
        // The largest overlap, kept in lanes chunk by chunk, is the deepest
        // pair's: to round-off in the distance (1e-16 of 2r, about 5e-15 of
        // the lattice's 7 um overlaps; 1e-9 leaves room for the kernel's
        // other order of operations).
        assert!((widest - deepest).abs() <= 1e-9 * deepest, "largest overlap {widest}, brute force {deepest}");
        let tol = 1e-12 * scale;
        for k in 0..n {
            assert!((s.force[k] - f[k]).length() <= tol, "grain {k}: force {:?}, brute force {:?}", s.force[k], f[k]);
            assert!(
                (s.torque[k] - tq[k] * r).abs() <= tol * r,
                "grain {k}: torque {}, brute force {}",
                s.torque[k],
                tq[k] * r
            );
        }
        // Newton's third law, up to round-off.
        let total: DVec2 = s.force.iter().copied().sum();
        assert!(total.length() <= tol * n as f64, "net force {total:?}");
        n
    }

    /// The pair kernel in pieces cut to the threads' ranges (smaller ones at
    /// each range's end, on 2 and 3 threads) gives the bits of the kernel
    /// in uniform pieces on one thread: pair forces, histories, the first
    /// grains' sums, the count and the largest overlap.
    #[test]
    fn the_pair_kernel_in_end_pieces_gives_the_one_thread_bits() {
        let (mut s, p) = crate::test_lattice(40, 40, 1.65e-4, 4242);
        let mut pairs = PairList::default();
        crate::dem::neighbour::rebuild(&mut s, &mut pairs, &p, DT);
        // Some history, so that the kernel's shear update is compared too.
        pair_kernel(&mut s, &mut pairs, &p, DT);
        // On `threads`, on the kernel's own layout or (`moves`) on ranges
        // moved off the equal-pair cut, as `par::Layout`'s passes move them,
        // kept for this list so that the kernel runs on them.
        let run = |threads: usize, moves: &[i64]| {
            let (mut s, mut pairs) = (s.clone(), pairs.clone());
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let n = s.len();
            let out = pool.install(|| {
                if !moves.is_empty() {
                    let first = &pairs.parts().first;
                    let layout =
                        piece_layout(n, KERNEL_GRAINS, END_GRAINS, 0, pair_work_before(first, KERNEL_GRAINS), moves);
                    assert!(layout.moved()[1] != 0, "{moves:?}: {:?}", layout.moved());
                    KERNEL_LAYOUT.set(LayoutCache::holding(first, pairs.builds, n, 0, layout));
                }
                pair_kernel(&mut s, &mut pairs, &p, DT)
            });
            let parts = pairs.parts();
            let f: Vec<_> = parts.force.iter().map(|f| (f.f.x.to_bits(), f.f.y.to_bits(), f.ft.to_bits())).collect();
            let sh: Vec<_> = parts.shear.iter().map(|x| x.to_bits()).collect();
            let g: Vec<_> =
                s.force.iter().zip(&s.torque).map(|(f, t)| (f.x.to_bits(), f.y.to_bits(), t.to_bits())).collect();
            (out.0, out.1.to_bits(), f, sh, g)
        };
        let one = run(1, &[]);
        assert!(one.0 > 1000, "the lattice should be in contact: {} contacts", one.0);
        for threads in [2, 3] {
            // The pieces this thread count gets: smaller ones at each range's end.
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let first = &pairs.parts().first;
            let layout = pool.install(|| {
                piece_layout(s.len(), KERNEL_GRAINS, END_GRAINS, 0, pair_work_before(first, KERNEL_GRAINS), &[])
            });
            let (starts, ranges) = (&layout.starts, &layout.ranges);
            assert!(starts.windows(2).any(|w| w[1] - w[0] < KERNEL_GRAINS) && ranges.len() == threads + 1);
            assert_eq!(run(threads, &[]), one, "{threads} threads");
        }
        for moves in [[0, -333, 0], [0, 200, 700]] {
            assert_eq!(run(3, &moves), one, "ranges moved by {moves:?}");
        }
    }

    /// The law in lanes, as LLVM vectorises it (two lanes, four where the
    /// CPU has AVX2, eight where it has AVX-512), against the law one contact
    /// at a time in plain scalar code: the same bits, for both laws,
    /// sticking and sliding contacts, a count that leaves a remainder after
    /// the vector body.
    #[test]
    fn law_in_lanes_is_the_scalar_law_to_the_bit() {
        let p = params();
        let mut unit = crate::test_unit(987654321);
        let mut rnd = move || unit() - 0.5;
        let m = PAIR_CHUNK - 3;
        let mut lanes = Lanes::boxed();
        for q in 0..m {
            let r = 8.25e-5 * (1.0 + 0.2 * rnd());
            // Overlaps of 0 to 10% of the reach, in any direction.
            let (angle, dist) = (std::f64::consts::TAU * rnd(), 2.0 * r * (0.95 + 0.1 * rnd()));
            (lanes.sep_x[q], lanes.sep_y[q]) = (dist * angle.cos(), dist * angle.sin());
            lanes.reach[q] = 2.0 * r;
            (lanes.dv_x[q], lanes.dv_y[q]) = (rnd(), rnd());
            (lanes.spin_i[q], lanes.spin_j[q]) = (0.5 * rnd(), 0.5 * rnd());
            // Some springs loaded past the Coulomb limit, so some contacts slide.
            lanes.history[q] = 2e-5 * rnd();
            (lanes.r_i[q], lanes.r_j[q]) = (r, r * (1.0 + 0.1 * rnd()));
            (lanes.m_i[q], lanes.m_j[q]) = (2.5e-8 * (1.0 + rnd()), 2.5e-8 * (1.0 + rnd()));
        }
        let hertz = HertzMindlin { normal_pa: 7e6, tangential_pa: 9e6, alpha: 0.25 };
        fn check<L: ContactModel>(lanes: &mut Lanes, law: L, p: &DemParams, m: usize) {
            let bits = |l: &Lanes, q: usize| [l.fx[q], l.fy[q], l.ft[q], l.shear[q], l.delta[q]].map(f64::to_bits);
            let mut slid = 0;
            // Each width this CPU has, and the dispatched one last.
            let mut widths: Vec<(&str, Vec<_>)> = Vec::new();
            let mut run = |name, lanes: &mut Lanes, f: &dyn Fn(&mut Lanes)| {
                // Every output stale, so that a width that leaves one unwritten fails.
                for out in [&mut lanes.fx, &mut lanes.fy, &mut lanes.ft, &mut lanes.shear, &mut lanes.delta] {
                    out[..m].fill(f64::NAN);
                }
                f(lanes);
                widths.push((name, (0..m).map(|q| bits(lanes, q)).collect()));
            };
            run("two lanes", lanes, &|l| l.law(&law, p, DT, m));
            #[cfg(target_arch = "x86_64")]
            {
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2.
                    run("AVX2", lanes, &|l| unsafe { law_avx2(l, &law, p, DT, m) });
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512 F.
                    run("AVX-512", lanes, &|l| unsafe { law_avx512(l, &law, p, DT, m) });
                }
            }
            run("dispatched", lanes, &|l| law_in_lanes(l, &law, p, DT, m));
            for q in 0..m {
                let l = &*lanes;
                let d = DVec2::new(l.sep_x[q], l.sep_y[q]);
                let dist = d.length();
                let (n, dv) = (d / dist, DVec2::new(l.dv_x[q], l.dv_y[q]));
                let t = DVec2::new(-n.y, n.x);
                let (delta, vn, vt) = (l.reach[q] - dist, dv.dot(n), dv.dot(t) + l.spin_i[q] + l.spin_j[q]);
                let c = law.pair(p, DT, l.r_i[q], l.r_j[q], l.m_i[q], l.m_j[q], delta, vn, vt, l.history[q]);
                let f = -c.fn_n * n + c.ft_n * t;
                let scalar = [f.x, f.y, c.ft_n, c.shear_m, delta].map(f64::to_bits);
                for (name, width) in &widths {
                    assert_eq!(width[q], scalar, "contact {q}, {name}");
                }
                slid += (c.ft_n.abs() >= p.mu * c.fn_n.abs()) as usize;
            }
            assert!(slid > m / 10 && slid < m - m / 10, "{slid} of {m} contacts slide");
        }
        check(&mut lanes, Linear, &p, m);
        check(&mut lanes, hertz, &p, m);
    }
    /// The touch test eight pairs at a time in AVX-512 (where the CPU has it)
    /// against the test one pair at a time on the listed pairs of a bed
    /// across the periodic seam: the same touching pairs in the same slots
    /// with the same separations, sums of radii and histories, and every
    /// pair's force and history cleared, for chunks of every length mod 8.
    #[test]
    fn the_touch_test_in_vectors_is_the_test_pair_by_pair() {
        let (mut s, p) = crate::test_lattice(40, 40, 1.65e-4, 2024);
        let mut pairs = PairList::default();
        crate::dem::neighbour::rebuild(&mut s, &mut pairs, &p, DT);
        // Histories and forces from one evaluation, so that the clears show;
        // then the grains moved by up to a tenth of a radius each way, so
        // that about half the listed pairs come apart.
        pair_kernel(&mut s, &mut pairs, &p, DT);
        let mut unit = crate::test_unit(77);
        for x in &mut s.pos {
            *x += 1.65e-5 * DVec2::new(2.0 * unit() - 1.0, 2.0 * unit() - 1.0);
        }
        let parts = pairs.parts();
        let w = p.width_m;
        let seam = |l: usize| (s.pos[parts.j[l] as usize].x - s.pos[parts.i[l] as usize].x).abs() > 0.5 * w;
        assert!((0..parts.i.len()).any(seam), "some listed pairs should cross the periodic seam");
        if !touch_in_vectors(s.len()) {
            eprintln!("this CPU has no AVX-512: only the pair-by-pair test runs");
        }
        let (mut touching, mut listed) = (0, 0);
        for (q0, len) in [(0, PAIR_CHUNK), (PAIR_CHUNK, PAIR_CHUNK - 1), (2000, 203), (3000, 7), (4000, 1)] {
            let range = q0..q0 + len;
            let (ii, jj) = (&parts.i[range.clone()], &parts.j[range.clone()]);
            let run = |vectors: bool| {
                let mut lanes = Lanes::boxed();
                let (mut shear, mut force) = (parts.shear[range.clone()].to_vec(), parts.force[range.clone()].to_vec());
                let vectors = vectors && touch_in_vectors(s.len());
                let grains = Grains { pos: &s.pos, vel: &s.vel, omega: &s.omega, radius: &s.radius };
                // With the prefetches' indices, as a large store's kernel passes them.
                let ahead = &parts.j[(q0 + PREFETCH_PAIRS).min(parts.j.len())..];
                let m = lanes.touching(vectors, ii, jj, &mut shear, &mut force, grains, ahead, w);
                let slots: Vec<_> = (0..m)
                    .map(|q| {
                        let f = [lanes.sep_x[q], lanes.sep_y[q], lanes.reach[q], lanes.history[q]];
                        (lanes.pair[q], f.map(f64::to_bits))
                    })
                    .collect();
                let cleared = shear.iter().all(|x| x.to_bits() == 0)
                    && force.iter().all(|f| [f.f.x, f.f.y, f.ft].iter().all(|x| x.to_bits() == 0));
                (slots, cleared)
            };
            let (one, cleared) = run(false);
            assert!(cleared, "pairs {q0}..: the pair-by-pair test clears every pair");
            let (vectors, cleared) = run(true);
            assert!(cleared, "pairs {q0}..: the vectors clear every pair");
            let differ = one.iter().zip(&vectors).position(|(a, b)| a != b);
            assert!(
                differ.is_none() && one.len() == vectors.len(),
                "pairs {q0}..{}: {} and {} touching, first different slot {differ:?}",
                q0 + len,
                one.len(),
                vectors.len()
            );
            // The pairs it found are the ones that touch, by the brute test.
            let brute: Vec<u16> = (0..len)
                .filter(|&l| {
                    let (a, b) = (ii[l] as usize, jj[l] as usize);
                    let d = DVec2::new(crate::min_image_x(s.pos[b].x - s.pos[a].x, w), s.pos[b].y - s.pos[a].y);
                    d.length() < s.radius[a] + s.radius[b]
                })
                .map(|l| l as u16)
                .collect();
            assert_eq!(one.iter().map(|x| x.0).collect::<Vec<_>>(), brute, "pairs {q0}..");
            assert!(parts.shear[range].iter().any(|&x| x != 0.0), "pairs {q0}..: some history to clear");
            (touching, listed) = (touching + one.len(), listed + len);
        }
        // Both kinds in numbers, so that the compaction is tested.
        assert!(touching > listed / 4 && touching < listed - listed / 8, "{touching} of {listed} pairs touch");
    }
}
