//! ECS resources: the run's parameters, its clock, and the cell-sorted
//! structure-of-arrays that the hot loops work on.

use bevy_ecs::prelude::*;
use glam::DVec2;

/// The time steps of a run, the one place every system reads them from.
#[derive(Resource, Clone, Copy, Debug, PartialEq)]
pub struct TimeSteps {
    /// Particle step dt_p [s].
    pub particle_step_s: f64,
    /// Particle steps per gas step.
    pub substeps_per_gas_step: u32,
}

impl TimeSteps {
    /// The paper's particle step [s], for kernel tests.
    pub const PAPER_PARTICLE_STEP_S: f64 = 2e-6;

    /// The steps of a scene.
    pub fn of(t: &crate::scenario::TimeParams) -> TimeSteps {
        TimeSteps { particle_step_s: t.particle_step_s, substeps_per_gas_step: t.substeps_per_gas_step }
    }

    /// The gas step dt_f = substeps x dt_p [s]: the one definition
    /// (`TimeParams::gas_step_s` is this of the scene's steps).
    pub fn gas_step_s(&self) -> f64 {
        self.particle_step_s * self.substeps_per_gas_step as f64
    }
}

/// Contact and boundary parameters in the form the kernels use (derived from the scenario).
#[derive(Resource, Clone, Debug, PartialEq)]
pub struct DemParams {
    /// Spring stiffness k_s, normal and tangential [N/m].
    pub k_n_m: f64,
    /// Normal dashpot eta [N s/m].
    pub eta_n_s_m: f64,
    /// Tangential dashpot [N s/m].
    pub eta_t_n_s_m: f64,
    /// Coulomb friction coefficient, dimensionless.
    pub mu: f64,
    /// Gravity vector [m/s^2].
    pub gravity_m_s2: DVec2,
    /// Periodic width [m].
    pub width_m: f64,
    /// Height of the reflective top [m].
    pub height_m: f64,
    /// Verlet skin [m].
    pub skin_m: f64,
    /// Rebuild the pair list every step instead of when grains moved half the skin.
    pub rebuild_every_step: bool,
    /// Fast grains' skin lasts them this many steps at their build speed (0: one skin for all).
    pub adaptive_skin_steps: f64,
    /// The contact law the kernels run; `Linear` reads `k_n_m` and the dampings above.
    pub law: ContactLaw,
}

/// The contact law of the kernels, with the parameters a law of its own needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ContactLaw {
    /// Linear spring-dashpot (Eqs. 16-17) with `DemParams::k_n_m`, `eta_n_s_m`, `eta_t_n_s_m`.
    Linear,
    /// Hertz-Mindlin.
    HertzMindlin(HertzMindlin),
}

/// Hertz-Mindlin constants for grains of one material (and a wall of the same).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HertzMindlin {
    /// `(4/3) E*` with `E* = E / (2 (1 - nu^2))` [Pa]: the normal force is
    /// this times `sqrt(R*) delta^(3/2)`.
    pub normal_pa: f64,
    /// `8 G*` with `G* = E / (4 (2 - nu) (1 + nu))` [Pa]: the tangential
    /// stiffness is this times `sqrt(R* delta)`.
    pub tangential_pa: f64,
    /// Tsuji's alpha, dimensionless: the dashpot `alpha sqrt(m* k) delta^(1/4)`
    /// (k = `normal_pa sqrt(R*)`, or `tangential_pa sqrt(R*)` along t) gives the
    /// target restitution at any impact speed.
    pub alpha: f64,
}

impl DemParams {
    /// The paper's contact law (k = 1500 N/m, eta = eta_t = 0.002 N s/m,
    /// mu = 0.4, skin 0.2 d for d = 0.33 mm) in a `width_m` x `height_m` box
    /// without gravity: a starting point for kernel tests, at the paper's
    /// particle step [`TimeSteps::PAPER_PARTICLE_STEP_S`].
    pub fn paper(width_m: f64, height_m: f64) -> DemParams {
        // The pair list's settings are the scenes' defaults, from the one
        // place that sets them.
        let nb = crate::scenario::Neighbour::default();
        DemParams {
            k_n_m: 1500.0,
            eta_n_s_m: 0.002,
            eta_t_n_s_m: 0.002,
            mu: 0.4,
            gravity_m_s2: DVec2::ZERO,
            width_m,
            height_m,
            // The default skin fraction of the paper's 0.33 mm grains.
            skin_m: nb.skin_fraction * 3.3e-4,
            rebuild_every_step: nb.rebuild == crate::scenario::Rebuild::EveryStep,
            adaptive_skin_steps: nb.adaptive_skin_steps as f64,
            law: ContactLaw::Linear,
        }
    }
}

/// Simulated time.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Clock {
    /// Particle steps taken.
    pub step: u64,
    /// Simulated time [s].
    pub time_s: f64,
}

/// The grains as cell-sorted structure-of-arrays: index `k` is the k-th grain in
/// cell order since the last neighbour build, not its id. Authoritative during
/// stepping; ECS components are written back from it when something outside the
/// hot loop needs them.
#[derive(Resource, Clone, Debug, Default)]
pub struct GrainStore {
    /// ECS entity of each grain.
    pub entity: Vec<Entity>,
    /// Stable grain id.
    pub id: Vec<u32>,
    /// Centre [m].
    pub pos: Vec<DVec2>,
    /// Velocity [m/s].
    pub vel: Vec<DVec2>,
    /// Spin [rad/s].
    pub omega: Vec<f64>,
    /// Radius [m].
    pub radius: Vec<f64>,
    /// 1 / mass [1/kg]; 0 for a fixed grain.
    pub inv_mass: Vec<f64>,
    /// 1 / moment of inertia [1/(kg m^2)]; 0 for a fixed grain.
    pub inv_inertia: Vec<f64>,
    /// Mass [kg] (kept for fixed grains too, for energies and gravity).
    pub mass: Vec<f64>,
    /// Force at the last step except gravity: contacts, walls and fluid [N].
    pub force: Vec<DVec2>,
    /// Torque at the last step: contacts, walls and fluid [N m].
    pub torque: Vec<f64>,
    /// Tangential spring displacement of the bottom-wall contact [m] (0 when not touching).
    pub wall_shear: Vec<f64>,
    /// Contacts (grains and walls) at the last write-back (counted there, not in the hot loop).
    pub contacts: Vec<u16>,
    /// Position at the last neighbour build [m].
    pub pos_at_build: Vec<DVec2>,
    /// 1 / reach^2 of each grain since the last build [1/m^2]: the grain may
    /// move `reach` before the pair list must be rebuilt (half the skin, or
    /// more for a fast grain; see `systems::neighbour`).
    pub inv_reach2: Vec<f64>,
    /// Grains from this index on cannot touch the bottom wall before the next
    /// neighbour build: each was more than its reach above it at the build.
    /// The build sorts the grains by row from the bottom, so the ones that
    /// can are near the front and the wall pass stops here. `None`: not known
    /// since the store was made (every grain is looked at).
    pub wall_reach_end: Option<usize>,
    /// Fluid force (drag and Magnus) on the grain, frozen over a gas step [N]
    /// (empty without a gridded gas model).
    pub fluid_force: Vec<DVec2>,
    /// Fluid torque Eq. (15), frozen over a gas step [N m] (empty without a gridded gas model).
    pub fluid_torque: Vec<f64>,
    /// True for a ghost: a copy of a grain that another MPI rank owns, kept
    /// for the contacts of this rank's grains and refreshed every step
    /// (empty when the run is not decomposed: every grain is this process's).
    pub ghost: Vec<bool>,
}

impl GrainStore {
    /// Number of grains.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// True when there are no grains.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// True when grain `k` is held fixed.
    pub fn is_fixed(&self, k: usize) -> bool {
        self.inv_mass[k] == 0.0
    }
}

/// The half pair list: every pair of grains closer than the sum of radii plus
/// the skin, once, in CSR form by first grain, with its contact history.
///
/// The structure (which grains pair, both CSR tables) is private and can only
/// be made by [`PairList::from_parts`], which checks it, or by the pair-list
/// build through [`PairList::from_parts_unchecked`]: the contact kernels index
/// grains by it without bounds checks, so a list whose indices disagreed with
/// its tables must not exist. The per-pair state (shear and force) is open to
/// change through [`PairList::state_mut`].
#[derive(Resource, Clone, Debug, Default)]
pub struct PairList {
    parts: PairParts,
    /// Number of builds so far.
    pub builds: u64,
}

/// The arrays of a [`PairList`], for building one and taking one apart.
/// With `n` grains (`first.len() == n + 1`) a list is well formed when
/// [`PairParts::check`] says so; the empty list (every array empty) is the
/// one made before the first build.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PairParts {
    /// First grain (store index) of each pair.
    pub i: Vec<u32>,
    /// Second grain (store index) of each pair.
    pub j: Vec<u32>,
    /// Tangential spring displacement along `t = (-n_y, n_x)`, `n` from i to j [m].
    pub shear: Vec<f64>,
    /// The pair's force at the last step (zero when apart); after a rebuild,
    /// unspecified until the pairs are next evaluated.
    pub force: Vec<PairForce>,
    /// CSR by first grain: the pairs of grain k as first grain are `first[k]..first[k+1]`.
    pub first: Vec<u32>,
    /// CSR by second grain: `second_pairs[second[k]..second[k+1]]` are the pairs with k second.
    pub second: Vec<u32>,
    pub second_pairs: Vec<u32>,
}

impl PairParts {
    /// Whether these arrays form a pair list over `first.len() - 1` grains:
    /// every per-pair array as long as `i`; `first` and `second` offsets from
    /// 0, nondecreasing, ending at the number of pairs; the pairs of
    /// `first[k]..first[k+1]` have k as first grain and a second grain below
    /// n; `second_pairs` lists every pair once, those of `second[k]..second[k+1]`
    /// having k as second grain. Err says which condition fails, and where.
    /// O(pairs + grains).
    pub fn check(&self) -> Result<(), String> {
        let np = self.i.len();
        if self.first.is_empty() {
            let all_empty = self.j.is_empty() && self.shear.is_empty() && self.force.is_empty();
            return if np == 0 && all_empty && self.second.is_empty() && self.second_pairs.is_empty() {
                Ok(())
            } else {
                Err("first is empty but the list has pairs or a second-grain table".into())
            };
        }
        let n = self.first.len() - 1;
        for (name, len) in [("j", self.j.len()), ("shear", self.shear.len()), ("force", self.force.len())] {
            if len != np {
                return Err(format!("{name} has {len} entries for {np} pairs (the length of i)"));
            }
        }
        if self.second.len() != n + 1 || self.second_pairs.len() != np {
            return Err(format!(
                "second has {} entries and second_pairs {} for {n} grains and {np} pairs (need {} and {np})",
                self.second.len(),
                self.second_pairs.len(),
                n + 1
            ));
        }
        for (name, offsets) in [("first", &self.first), ("second", &self.second)] {
            if offsets[0] != 0 || offsets[n] as usize != np || offsets.windows(2).any(|w| w[0] > w[1]) {
                return Err(format!("{name} is not nondecreasing offsets from 0 to {np}"));
            }
        }
        let mut seen = vec![false; np];
        for k in 0..n {
            for q in self.first[k] as usize..self.first[k + 1] as usize {
                if self.i[q] as usize != k || self.j[q] as usize >= n {
                    return Err(format!(
                        "pair {q} is ({}, {}): in first grain {k}'s range it must be ({k}, below {n})",
                        self.i[q], self.j[q]
                    ));
                }
            }
            for s in self.second[k] as usize..self.second[k + 1] as usize {
                let q = self.second_pairs[s] as usize;
                if q >= np || seen[q] || self.j[q] as usize != k {
                    return Err(format!("second_pairs[{s}] = {q} is not a pair with grain {k} second, listed once"));
                }
                seen[q] = true;
            }
        }
        Ok(())
    }
}

impl PairList {
    /// A list from its arrays, checked ([`PairParts::check`]).
    pub fn from_parts(parts: PairParts, builds: u64) -> Result<PairList, String> {
        parts.check()?;
        Ok(PairList { parts, builds })
    }

    /// A list from its arrays, unchecked in release builds (checked in debug
    /// builds): the pair-list build, whose every build would otherwise pay
    /// for passes over all pairs that prove what its construction already does.
    ///
    /// # Safety
    /// `parts` must pass [`PairParts::check`]: the contact kernels read grains
    /// by the list's indices without bounds checks.
    pub unsafe fn from_parts_unchecked(parts: PairParts, builds: u64) -> PairList {
        debug_assert_eq!(parts.check(), Ok(()));
        PairList { parts, builds }
    }

    /// The arrays, given up (e.g. to reuse their memory in the next build).
    pub fn into_parts(self) -> (PairParts, u64) {
        (self.parts, self.builds)
    }

    /// The arrays, to read.
    pub fn parts(&self) -> &PairParts {
        &self.parts
    }

    /// Number of listed pairs (touching or not).
    pub fn len(&self) -> usize {
        self.parts.i.len()
    }

    pub fn is_empty(&self) -> bool {
        self.parts.i.is_empty()
    }

    /// The per-pair state (shear and force) to change in place, beside the
    /// structure to read: what the kernel that evaluates the pairs needs.
    pub fn state_mut(&mut self) -> PairStateMut<'_> {
        let p = &mut self.parts;
        PairStateMut { i: &p.i, j: &p.j, first: &p.first, shear: &mut p.shear, force: &mut p.force }
    }
}

/// A [`PairList`] opened for evaluating its pairs ([`PairList::state_mut`]):
/// the structure read-only, the per-pair state writable.
pub struct PairStateMut<'a> {
    pub i: &'a [u32],
    pub j: &'a [u32],
    pub first: &'a [u32],
    /// Tangential spring displacement [m] of each pair (as [`PairParts::shear`]).
    pub shear: &'a mut [f64],
    pub force: &'a mut [PairForce],
}

/// What a pair contact exerts, kept together because the force sum reads both.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairForce {
    /// Force on grain i [N] (grain j gets minus it).
    pub f: DVec2,
    /// Tangential force on i along t [N]; the torque on both grains is `r * ft`.
    pub ft: f64,
}

/// Counters of the last particle step, for time series and benchmarks.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepStats {
    /// Grain-grain contacts (overlapping pairs).
    pub pair_contacts: u64,
    /// Grain-wall contacts.
    pub wall_contacts: u64,
    /// Largest overlap of any contact [m].
    pub max_overlap_m: f64,
}

/// Impulse the bottom wall has given the grains since the first step [N s]:
/// each particle step adds its summed wall force times the step (the force
/// computed before the first step is not counted: that step's kick counts it).
/// With the fluid's impulse it closes the grains' momentum budget, and its
/// horizontal part is the shear stress the bed puts on the wall.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WallLedger {
    pub impulse_n_s: DVec2,
}

/// When the next sample is due.
#[derive(Resource, Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SampleClock {
    /// Interval between samples [s].
    pub interval_s: f64,
    /// Time of the next sample [s].
    pub next_s: f64,
}

impl SampleClock {
    /// True when the clock has reached the next sample time (half a particle step of slack,
    /// so that rounding of `time_s` never skips a sample).
    ///
    /// ```
    /// use saltecs_components::{Clock, SampleClock};
    /// let s = SampleClock { interval_s: 1e-3, next_s: 1e-3 };
    /// assert!(!s.due(&Clock { step: 499, time_s: 499.0 * 2e-6 }, 2e-6));
    /// assert!(s.due(&Clock { step: 500, time_s: 500.0 * 2e-6 }, 2e-6));
    /// ```
    pub fn due(&self, clock: &Clock, dt_s: f64) -> bool {
        clock.time_s + 0.5 * dt_s >= self.next_s
    }

    /// Moves the next sample time past the clock, once this instant's sample is taken.
    pub fn advance(&mut self, clock: &Clock, dt_s: f64) {
        while self.due(clock, dt_s) {
            self.next_s += self.interval_s;
        }
    }
}

/// How sums over this process's grains become the whole bed's when the bed
/// is split over MPI ranks: the gas cells' void fraction and drag sums and
/// the bed-surface profile are summed over the ranks, so that every rank
/// solves the same gas and measures the same bed. Absent: this process has
/// every grain. Plain function pointers, so that the systems need no MPI.
#[derive(Resource, Clone, Copy, Debug)]
pub struct RankSums {
    /// This process's rank and the number of ranks.
    pub rank: usize,
    pub ranks: usize,
    /// Replaces each entry by its sum over the ranks (the same numbers on every rank).
    pub sum: fn(&mut [f64]),
    /// The largest value of any rank.
    pub max: fn(f64) -> f64,
}

impl RankSums {
    /// Sums an array of vectors over the ranks.
    pub fn sum_vec2(&self, v: &mut [DVec2]) {
        let mut flat: Vec<f64> = v.iter().flat_map(|p| [p.x, p.y]).collect();
        (self.sum)(&mut flat);
        for (p, c) in v.iter_mut().zip(flat.chunks_exact(2)) {
            *p = DVec2::new(c[0], c[1]);
        }
    }
}

impl GrainStore {
    /// False for a ghost (a copy of another rank's grain, see `ghost`).
    #[inline]
    pub fn is_own(&self, k: usize) -> bool {
        self.ghost.is_empty() || !self.ghost[k]
    }

    /// Whether this process counts the pair of entries `i` and `j` in a sum
    /// over the bed's pairs: split over MPI ranks a pair with a ghost is on
    /// two ranks, and the rank that owns its lower-id grain counts it.
    #[inline]
    pub fn counts_pair(&self, i: usize, j: usize) -> bool {
        self.is_own(if self.id[i] < self.id[j] { i } else { j })
    }
}

/// Neighbour-search bookkeeping.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NeighbourState {
    /// Largest (displacement / reach)^2 of any grain since the last build, dimensionless:
    /// above 1 the pair list must be rebuilt.
    pub max_reach_frac2: f64,
    /// Force a rebuild at the next step (set after the state was changed from outside).
    pub force_rebuild: bool,
    /// How the builds order and size things when the grains are split over
    /// MPI ranks (default: a single process). Not in checkpoints: the
    /// decomposition sets it when it starts.
    #[serde(skip)]
    pub build: BuildOptions,
}

/// What a pair-list build takes from outside the store when the store holds
/// only part of the bed (an MPI rank's grains and its ghosts).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BuildOptions {
    /// The store is an MPI rank's part of the bed. Then the grains of a cell
    /// are ordered by id, not by their order before the build, so that any
    /// part of the bed is sorted as a subsequence of the whole bed in the same
    /// cells (each grain's pairs, and the order its forces are summed in, do
    /// not depend on how the bed is split); and the builds are the rank
    /// exchange's, which moves grains between ranks first
    /// (`SubstepSet::Exchange`), not the `Bin` set's.
    pub part_of_bed: bool,
    /// The largest radius of the whole bed [m] (0: the store's own), so that
    /// every rank bins on the same cells and caps the reach alike.
    pub r_max_m: f64,
}

/// Phases whose wall time a run accounts for (as LAMMPS's timing breakdown).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Phase {
    /// First half kick, drift, wrap and reflection.
    Integrate,
    /// Binning and pair-list builds.
    Bin,
    /// Pair contact forces and their sum onto grains.
    Contacts,
    /// Bottom-wall contacts.
    Walls,
    /// Gas solve.
    Gas,
    /// Drag, Magnus, fluid torque and their reaction on the gas.
    Coupling,
    /// Store -> components write-back.
    Writeback,
    /// Probes.
    Probes,
    /// Output sinks.
    Output,
}

impl Phase {
    pub const ALL: [Phase; 9] = [
        Phase::Integrate,
        Phase::Bin,
        Phase::Contacts,
        Phase::Walls,
        Phase::Gas,
        Phase::Coupling,
        Phase::Writeback,
        Phase::Probes,
        Phase::Output,
    ];

    /// Lower-case name, as in `run.json`.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Integrate => "integrate",
            Phase::Bin => "bin",
            Phase::Contacts => "contacts",
            Phase::Walls => "walls",
            Phase::Gas => "gas",
            Phase::Coupling => "coupling",
            Phase::Writeback => "writeback",
            Phase::Probes => "probes",
            Phase::Output => "output",
        }
    }
}

/// Wall time spent per phase [s].
#[derive(Resource, Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhaseTimes {
    pub seconds: [f64; 9],
}

impl PhaseTimes {
    /// Adds the time since `start` to `phase`.
    #[inline]
    pub fn add(&mut self, phase: Phase, start: std::time::Instant) {
        self.seconds[phase as usize] += start.elapsed().as_secs_f64();
    }

    /// Seconds spent in `phase`.
    pub fn get(&self, phase: Phase) -> f64 {
        self.seconds[phase as usize]
    }
}

/// The sand-bed surface, measured from the grains (`systems::measure`).
///
/// Definition: the horizontally averaged solid volume fraction profile phi(y)
/// (each grain a sphere cut exactly by horizontal slabs), smoothed over two
/// grain diameters to remove the layering; `phi_bed` is its largest value, and
/// the surface is the lowest height above that maximum where the smoothed
/// profile falls to `phi_bed / 2`. Every height "above the bed" is `y - y_m`.
/// Grains whose smoothed solid fraction stays below 0.2 are no bed: the
/// surface is then the wall (0).
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BedSurface {
    /// Height of the surface above the bottom wall [m] (0 when there is no bed).
    pub y_m: f64,
    /// Solid volume fraction inside the bed, dimensionless.
    pub phi_bed: f64,
    /// Simulated time of the measurement [s].
    pub time_s: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three grains, pairs (0, 1), (0, 2), (1, 2), well formed.
    fn parts() -> PairParts {
        PairParts {
            i: vec![0, 0, 1],
            j: vec![1, 2, 2],
            shear: vec![0.0; 3],
            force: vec![PairForce::default(); 3],
            first: vec![0, 2, 3, 3],
            second: vec![0, 0, 1, 3],
            second_pairs: vec![0, 1, 2],
        }
    }

    #[test]
    fn a_well_formed_list_is_taken_and_the_empty_one_too() {
        let list = PairList::from_parts(parts(), 7).unwrap();
        assert_eq!((list.len(), list.builds), (3, 7));
        assert_eq!(list.into_parts().0, parts());
        assert!(PairList::from_parts(PairParts::default(), 0).unwrap().is_empty());
    }

    #[test]
    fn a_list_whose_indices_disagree_with_its_tables_is_refused_with_where() {
        let bad = |f: fn(&mut PairParts)| {
            let mut p = parts();
            f(&mut p);
            PairList::from_parts(p, 0).unwrap_err()
        };
        // A second grain outside the store: the kernels would read past the grains.
        assert!(bad(|p| p.j[2] = 3).contains("pair 2 is (1, 3)"));
        // A pair in grain 0's range whose first grain is 1.
        assert!(bad(|p| p.i[1] = 1).contains("pair 1 is (1, 2)"));
        assert!(bad(|p| p.first[3] = 4).contains("first is not nondecreasing offsets from 0 to 3"));
        assert!(bad(|p| p.first[1] = 4).contains("first is not"));
        assert!(bad(|p| p.second_pairs[1] = 0).contains("second_pairs[1] = 0"));
        assert!(bad(|p| p.second_pairs[2] = 9).contains("second_pairs[2] = 9"));
        assert!(bad(|p| p.shear.pop().map(drop).unwrap()).contains("shear has 2 entries for 3 pairs"));
        assert!(bad(|p| p.second.pop().map(drop).unwrap()).contains("second has 3 entries"));
        assert!(bad(|p| p.first.clear()).contains("first is empty"));
    }
}

/// The shear stress through horizontal planes, summed over every gas step
/// since the start (`systems::stress`): what the grains carry down through
/// each plane and what the gas carries. A probe differences two readings to
/// get a window's mean. At steady state the horizontally averaged momentum
/// balance says `tau_fluid + tau_grain = tau_top` at every height above the bed.
#[derive(Resource, Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StressSums {
    /// Height of each plane above the wall [m]: `(b + 1/2) spacing`, b = 0, 1, ...
    pub spacing_m: f64,
    pub planes: usize,
    /// Gas steps summed.
    pub steps: u64,
    /// Horizontal momentum the grains carried down through each plane [N s]:
    /// `m u` of every grain whose centre crossed it downwards in a gas step
    /// (its velocity at the end of that step), minus the same for upward crossings.
    pub crossing_n_s: Vec<f64>,
    /// The x contact force that the grains above each plane exert on those
    /// below it (pairs that straddle it), once per gas step, summed [N].
    pub contact_n: Vec<f64>,
    /// The gas model's shear stress at each plane, once per gas step, summed
    /// [Pa] (zero without a gridded gas).
    pub fluid_pa: Vec<f64>,
    /// Each grain's height [m] at the last gas step, by grain id (NaN: not seen yet).
    #[serde(with = "nan_as_null")]
    pub last_y_m: Vec<f64>,
}

impl StressSums {
    pub fn new(spacing_m: f64, planes: usize) -> StressSums {
        StressSums {
            spacing_m,
            planes,
            steps: 0,
            crossing_n_s: vec![0.0; planes],
            contact_n: vec![0.0; planes],
            fluid_pa: vec![0.0; planes],
            last_y_m: Vec::new(),
        }
    }

    /// Height of plane `b` [m].
    pub fn plane_y_m(&self, b: usize) -> f64 {
        (b as f64 + 0.5) * self.spacing_m
    }

    /// The planes strictly between heights `a` and `b` (either order), as a range of indices:
    /// plane p lies in `(min, max]`. Inlined, so that each caller's
    /// variant (the stress sums' AVX2 one) has its own `floor`s.
    #[inline]
    pub fn planes_between(&self, a: f64, b: f64) -> std::ops::Range<usize> {
        let (lo, hi) = if a < b { (a, b) } else { (b, a) };
        // Plane p is at (p + 1/2) s: the first above lo is ceil(lo/s - 1/2), clamped.
        let first = (lo / self.spacing_m - 0.5).floor() + 1.0;
        let last = (hi / self.spacing_m - 0.5).floor() + 1.0;
        let clamp = |x: f64| x.clamp(0.0, self.planes as f64) as usize;
        clamp(first)..clamp(last)
    }
}

/// Serde for float arrays with NaN ("not known yet") entries: NaN as `null`,
/// for JSON, which has no NaN.
pub mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        let opt: Vec<Option<f64>> = v.iter().map(|x| (!x.is_nan()).then_some(*x)).collect();
        opt.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<Option<f64>>::deserialize(d)?.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
    }
}
