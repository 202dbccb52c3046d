//! Beds split over MPI ranks: a spatial decomposition along x, the wind
//! direction, in which the box is periodic (cargo feature `mpi`).
//!
//! Rank r of N owns the grains whose centre lies in its slab
//! `[r W/N, (r+1) W/N)` of the width W ([`Slabs`]), and holds copies
//! (*ghosts*) of its neighbours' grains within the ghost width of the
//! facing edges. Two systems of the particle step do the work:
//! `SubstepSet::Exchange` after the drift, and `SubstepSet::Agree` at the
//! end of the step (the ranks agree whether a state went non-finite, so
//! that all stop at the same step).
//!
//! - Every step the ranks agree, with one allreduce, whether a build is due
//!   (some grain of any rank moved beyond its reach, or a build was asked for).
//! - Not due: each rank sends its neighbours the positions, velocities and
//!   spins of the grains they hold as ghosts (LAMMPS's forward communication).
//! - Due: the ghosts are dropped; each grain that left its slab goes to the
//!   rank that owns its x now, with every state column and the tangential
//!   history of its pairs; then each rank sends its neighbours its grains
//!   within the ghost width `2 max(r + reach)` of the facing edge, the
//!   farthest apart two listed grains can be. The build runs over owned
//!   grains and ghosts: the pairs of two grains that were here at the last
//!   build carry their history as without MPI, the pairs with a grain new
//!   here take it by grain ids.
//!
//! Why the grains' numbers do not depend on the number of ranks (without a
//! gridded gas; with one, see below): ghosts keep the
//! position their owner has (inside `[0, W)`), so a ghost sits in the cell it
//! has in the whole bed and the kernels' minimum image takes care of the
//! seam; the build bins on the whole bed's cells and orders a cell's grains
//! by id ([`BuildOptions`]), so a rank's store is a subsequence of the whole
//! bed's, each owned grain has the same pairs in the same order, and its
//! forces are summed in the same order. A pair that two ranks both evaluate
//! gets the same numbers on both. So a decomposed run without a gridded gas
//! gives the same trajectories, bit for bit, on any number of ranks (one
//! included); it
//! differs from a run without MPI only in the order of a cell's grains, at
//! round-off.
//!
//! The history a rank keeps is right for every pair with at least one grain
//! of its own: such a pair's two grains were both on the rank at the last
//! build if the pair was listed then (the ghost width covers every listed
//! pair), and a grain that arrives brings the history of all its pairs from
//! the rank that owned it. Pairs of two ghosts are evaluated too (it costs
//! less than sorting them out) and their forces and history are thrown away.
//!
//! The gas: every rank solves the whole gas (the column, or the SIMPLEC
//! grid) from the per-cell sums of all ranks' grains ([`RankSums`]: void
//! fraction, drag and Magnus sums, and the bed-surface profile, summed in
//! rank order), so every rank holds the same field and each gives its own
//! grains their fluid forces. The gas is not split: its cost per rank does
//! not fall with more ranks (see the README on when that matters). The sums
//! over a cell's grains are then added in another order on another number
//! of ranks, so a coupled run is the same run bit for bit on the same number
//! of ranks, and the same statistics on another.
//!
//! The slabs have equal widths. A bed is uneven along x only as far as the
//! saltation is, so the grains per rank differ by the airborne share's
//! unevenness (a few per cent in a steady state); the slowest rank sets the pace.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use bevy_ecs::prelude::*;
use mpi::collective::SystemOperation;
use mpi::point_to_point::MatchedReceiveVec;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use saltecs_components::*;
use saltecs_systems as sys;

use saltecs_components::scenario::Scenario;

use crate::scenario::LoadedScenario;
use crate::sim::Simulation;

/// The one tag of the exchanges: every exchange is one message each way
/// between each pair of neighbours, in the same order on both, and MPI keeps
/// the order of the messages between two ranks.
const TAG: i32 = 7;

/// Numbers per grain in an exchange of whole grains (see [`pack_grain`]).
const REC: usize = 18;

/// Numbers per ghost in the every-step refresh: x, y, u, v, omega.
const FWD: usize = 5;

/// The slabs of a decomposed bed: rank `rank` of `ranks` owns the grains
/// with x in `[rank W/ranks, (rank+1) W/ranks)`, W = `width_m` [m].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slabs {
    pub ranks: usize,
    pub rank: usize,
    pub width_m: f64,
}

impl Slabs {
    /// The rank that owns a grain at `x` [m] (x in `[0, W)`; outside, the nearer end slab).
    pub fn owner_of(&self, x: f64) -> usize {
        (((x / self.width_m) * self.ranks as f64).max(0.0) as usize).min(self.ranks - 1)
    }

    /// The left and right edges of this rank's slab [m].
    pub fn edges(&self) -> (f64, f64) {
        let w = self.width_m / self.ranks as f64;
        (self.rank as f64 * w, (self.rank + 1) as f64 * w)
    }

    /// The ranks to the left and right, across the periodic seam (with one
    /// rank, this one; with two, the other one both ways).
    pub fn left_right(&self) -> (usize, usize) {
        let n = self.ranks;
        ((self.rank + n - 1) % n, (self.rank + 1) % n)
    }

    /// The ranks next to this one, distinct and other than this one: none
    /// with one rank, one with two, else the left and the right.
    pub fn neighbours(&self) -> Vec<usize> {
        let (left, right) = self.left_right();
        match self.ranks {
            1 => vec![],
            2 => vec![left],
            _ => vec![left, right],
        }
    }
}

/// What a rank sends or receives in an exchange, and what it has counted.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ExchangeStats {
    /// Wall time in the exchanges between ranks, packing and waiting
    /// included, the pair-list builds they run not [s].
    pub seconds: f64,
    /// Wall time of the pair-list builds the regroupings ran [s].
    pub build_seconds: f64,
    /// Builds with a regrouping (grains moved, ghosts chosen anew).
    pub regroups: u64,
    /// Grains that arrived from another rank.
    pub arrived: u64,
    /// Ghosts held after the last build.
    pub ghosts: u64,
}

/// A rank's part of the decomposition: its slab, the bed's largest radius,
/// and who sends whom which ghosts.
#[derive(Resource, Debug)]
pub struct Decomposition {
    pub slabs: Slabs,
    /// Largest radius of the whole bed [m].
    pub r_max_m: f64,
    /// Grain density [kg/m^3], for the components of grains that arrive.
    density_kg_m3: f64,
    /// Whether the store has fluid-force columns (a gridded gas).
    fluid_columns: bool,
    /// [`Slabs::neighbours`], which every exchange goes to.
    neighbours: Vec<usize>,
    /// Store indices of the grains each neighbour holds as ghosts, in the
    /// order sent (`neighbours` order).
    send: Vec<Vec<u32>>,
    /// Store indices of the ghosts from each neighbour, in the order it sends them.
    recv: Vec<Vec<u32>>,
    /// The every-step refresh's buffers, kept from step to step.
    send_buf: Vec<Vec<f64>>,
    recv_buf: Vec<Vec<f64>>,
    pub stats: ExchangeStats,
}

impl Decomposition {
    /// A rank's decomposition over `slabs` of a scene whose store has fluid
    /// columns or not, with the ghost lists a checkpoint kept (empty: none yet).
    fn new(slabs: Slabs, r_max_m: f64, s: &Scenario, send: Vec<Vec<u32>>, recv: Vec<Vec<u32>>) -> Decomposition {
        let neighbours = slabs.neighbours();
        let k = neighbours.len();
        Decomposition {
            slabs,
            r_max_m,
            density_kg_m3: s.grains.density_kg_m3,
            fluid_columns: s.physics.gas.is_gridded(),
            neighbours,
            send,
            recv,
            send_buf: vec![Vec::new(); k],
            recv_buf: vec![Vec::new(); k],
            stats: ExchangeStats::default(),
        }
    }

    /// Puts the decomposition into a rank's world before its schedules are
    /// built: the rank sums, the build options of a part of the bed, itself.
    fn install(self, world: &mut World) {
        let (rank, ranks) = (self.slabs.rank, self.slabs.ranks);
        world.insert_resource(RankSums { rank, ranks, sum: sum_over_ranks_in_place, max: max_over_ranks });
        world.resource_mut::<NeighbourState>().build = BuildOptions { part_of_bed: true, r_max_m: self.r_max_m };
        world.insert_resource(self);
    }
}

/// Refuses slabs narrower than the widest ghost layer a scene can need
/// (ghosts come from the next ranks only), naming the rank count that fits.
fn check_slab_width(s: &Scenario, r_max_m: f64, ranks: usize) -> Result<(), String> {
    let need = max_ghost_width_m(r_max_m, s.neighbour.skin_fraction * s.grains.diameter_m);
    let slab = s.domain.width_m / ranks as f64;
    if ranks > 1 && slab < need {
        return Err(format!(
            "domain.width_m = {} m over {ranks} ranks gives slabs of {slab:.3e} m, below the ghost width {need:.3e} m \
             (2 x (largest radius + 4 radii)): use at most {} ranks",
            s.domain.width_m,
            ((s.domain.width_m / need).floor() as usize).max(1)
        ));
    }
    Ok(())
}

/// The decomposition's systems, in the particle step around the build.
pub struct Decomposed;
impl sys::Plugin for Decomposed {
    fn build(&self, s: &mut sys::Schedules) {
        s.substep
            .add_systems((exchange.in_set(sys::SubstepSet::Exchange), agree_health.in_set(sys::SubstepSet::Agree)));
    }
}

/// The world communicator (MPI must have been initialised, by [`init`]).
fn world() -> SimpleCommunicator {
    SimpleCommunicator::world()
}

/// Starts MPI for the process (the handle finalises it when dropped). The
/// steps call MPI from whichever thread of the pool runs them, one call at
/// a time, so MPI is asked for `Serialized`.
pub fn init() -> Result<mpi::environment::Universe, String> {
    let (universe, got) = mpi::initialize_with_threading(mpi::Threading::Serialized)
        .ok_or("MPI was initialised already in this process")?;
    if !matches!(got, mpi::Threading::Serialized | mpi::Threading::Multiple) {
        return Err(format!("this MPI gives threading level {got:?}; saltecs needs Serialized"));
    }
    Ok(universe)
}

/// Whether `mpirun` (Open MPI, MPICH or a PMIx launcher) started this
/// process: then the run is split over the ranks it started, one or more.
/// Started any other way, a build with MPI runs as one without it.
pub fn launched() -> bool {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"].iter().any(|v| std::env::var_os(v).is_some())
}

/// Whether this process runs split over MPI ranks ([`init`] was called).
pub fn active() -> bool {
    mpi::environment::is_initialized()
}

/// The sum of `x` over the ranks, on every rank.
pub fn sum_over_ranks(x: f64) -> f64 {
    let mut all = 0.0;
    world().all_reduce_into(&x, &mut all, SystemOperation::sum());
    all
}

/// Replaces each entry of `v` by its sum over the ranks, added in rank order
/// (an allgather, not MPI's reduction, whose order may vary between runs),
/// so that every rank has the same numbers, run after run.
pub fn sum_over_ranks_in_place(v: &mut [f64]) {
    let comm = world();
    let n = comm.size() as usize;
    if n == 1 || v.is_empty() {
        return;
    }
    let mut all = vec![0.0; v.len() * n];
    comm.all_gather_into(&v[..], &mut all[..]);
    let m = v.len();
    for (i, x) in v.iter_mut().enumerate() {
        *x = (0..n).fold(0.0, |acc, r| acc + all[r * m + i]);
    }
}

/// The largest `x` of any rank, on every rank.
pub fn max_over_ranks(x: f64) -> f64 {
    let mut all = 0.0;
    world().all_reduce_into(&x, &mut all, SystemOperation::max());
    all
}

/// This process's rank and the number of ranks.
pub fn rank_and_size() -> (usize, usize) {
    let w = world();
    (w.rank() as usize, w.size() as usize)
}

/// The largest ghost width a scene can need [m]: twice the largest radius
/// plus the largest reach (half the skin, or four radii for a fast grain).
pub fn max_ghost_width_m(r_max_m: f64, skin_m: f64) -> f64 {
    2.0 * (r_max_m + (0.5 * skin_m).max(4.0 * r_max_m))
}

/// This rank's part of a run of `scene` from `grains` (every rank passes
/// the whole bed; each keeps the grains of its slab). Refuses a scene the
/// decomposition does not handle yet, and slabs narrower than the ghost
/// width (ghosts come from the next ranks only).
pub fn decomposed(scene: &LoadedScenario, grains: &[GrainState], threads: usize) -> Result<Simulation, String> {
    let s = &scene.scenario;
    let (rank, ranks) = rank_and_size();
    let slabs = Slabs { ranks, rank, width_m: s.domain.width_m };
    let r_max = grains.iter().map(|g| 0.5 * g.diameter_m).fold(0.0, f64::max);
    check_slab_width(s, r_max, ranks)?;
    let mine: Vec<GrainState> =
        grains.iter().filter(|g| slabs.owner_of(g.pos.x.rem_euclid(s.domain.width_m)) == rank).cloned().collect();
    Simulation::new_with(scene, &mine, threads, &[&Decomposed], |world| {
        let n = world.resource::<GrainStore>().len();
        world.resource_mut::<GrainStore>().ghost = vec![false; n];
        Decomposition::new(slabs, r_max, s, Vec::new(), Vec::new()).install(world);
    })
}

/// What a checkpoint keeps of this rank's decomposition (`Manifest::decomposition`).
pub fn save(sim: &Simulation) -> serde_json::Value {
    let d = sim.world.resource::<Decomposition>();
    serde_json::json!({
        "rank": d.slabs.rank,
        "ranks": d.slabs.ranks,
        "send": d.send,
        "recv": d.recv,
        "regroups": d.stats.regroups,
        "arrived": d.stats.arrived,
    })
}

/// This rank's checkpoint folder root in a run folder: `<out>/rank-<r>/`
/// (its checkpoints in `checkpoints/` there, as a whole run's are in `<out>/checkpoints/`).
pub fn rank_dir(out: &Path) -> PathBuf {
    out.join(format!("rank-{:03}", rank_and_size().0))
}

/// The newest checkpoint that every rank of a split run wrote (a run killed
/// while writing one may have it on some ranks only).
pub fn agreed_checkpoint(out: &Path) -> Result<PathBuf, String> {
    let root = rank_dir(out).join("checkpoints");
    let steps: Vec<u64> = std::fs::read_dir(&root)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_string_lossy().strip_prefix("step-").and_then(|n| n.parse().ok()))
        .collect();
    let newest = steps.iter().copied().max().map_or(-1.0, |s| s as f64);
    let mut common = 0.0;
    world().all_reduce_into(&newest, &mut common, SystemOperation::min());
    if common < 0.0 {
        let (_, ranks) = rank_and_size();
        return Err(format!(
            "no checkpoint of a run split over {ranks} MPI ranks in `{}` (each rank's are in rank-NNN/checkpoints/; \
             a run is resumed on as many ranks as wrote it)",
            out.display()
        ));
    }
    let common = common as u64;
    if !steps.contains(&common) {
        return Err(format!("rank {}: no checkpoint of step {common} in `{}`", rank_and_size().0, root.display()));
    }
    Ok(root.join(format!("step-{common:012}")))
}

/// This rank's part of a run from a checkpoint (as
/// [`Simulation::from_checkpoint`]): a split run's own checkpoint on as many
/// ranks as wrote it (bit for bit), or a whole run's, which every rank reads
/// whole, keeping the grains of its slab (the others become ghosts, dropped
/// at the first step, when the ranks regroup: the contacts' history is kept).
pub fn from_checkpoint(
    scene: &LoadedScenario,
    ck: &crate::checkpoint::Checkpoint,
    branch: bool,
    threads: usize,
) -> Result<(Simulation, String), String> {
    let s = &scene.scenario;
    let (rank, ranks) = rank_and_size();
    let slabs = Slabs { ranks, rank, width_m: s.domain.width_m };
    let mut ck = ck.clone();
    let (mut send, mut recv, mut stats) = (Vec::new(), Vec::new(), ExchangeStats::default());
    let regroup = match &ck.manifest.decomposition {
        Some(v) => {
            let (r, n) = (v["rank"].as_u64().unwrap_or(0) as usize, v["ranks"].as_u64().unwrap_or(0) as usize);
            if (r, n) != (rank, ranks) {
                return Err(format!(
                    "this checkpoint is rank {r}'s of a run split over {n} ranks; resume it with mpirun -np {n}"
                ));
            }
            let lists = |k: &str| -> Vec<Vec<u32>> { serde_json::from_value(v[k].clone()).unwrap_or_default() };
            (send, recv) = (lists("send"), lists("recv"));
            stats.regroups = v["regroups"].as_u64().unwrap_or(0);
            stats.arrived = v["arrived"].as_u64().unwrap_or(0);
            stats.ghosts = recv.iter().map(|l| l.len() as u64).sum();
            false
        }
        None => {
            let st = &mut ck.store;
            st.ghost = (0..st.len()).map(|k| slabs.owner_of(st.pos[k].x) != rank).collect();
            true
        }
    };
    let r_max = max_over_ranks(ck.store.radius.iter().copied().fold(0.0, f64::max));
    check_slab_width(s, r_max, ranks)?;
    Simulation::from_checkpoint_with(scene, &ck, branch, threads, &[&Decomposed], |world| {
        // Ghosts have no entities.
        world.resource_scope(|world, mut store: Mut<GrainStore>| {
            for k in 0..store.len() {
                if store.ghost[k] {
                    world.despawn(store.entity[k]);
                    store.entity[k] = Entity::PLACEHOLDER;
                }
            }
        });
        world.resource_mut::<NeighbourState>().force_rebuild |= regroup;
        let mut d = Decomposition::new(slabs, r_max, s, send, recv);
        d.stats = stats;
        d.install(world);
    })
}

/// Sends `out[k]` to `ranks[k]` (without waiting) and meanwhile calls
/// `receive(k, ranks[k])` for each in order; returns once every send is done.
fn swap_with(
    comm: &SimpleCommunicator,
    ranks: &[usize],
    out: &[Vec<f64>],
    mut receive: impl FnMut(usize, mpi::topology::Process<'_>),
) {
    mpi::request::scope(|scope| {
        let sends: Vec<_> = ranks
            .iter()
            .zip(out)
            .map(|(&r, b)| comm.process_at_rank(r as i32).immediate_send_with_tag(scope, &b[..], TAG))
            .collect();
        for (k, &r) in ranks.iter().enumerate() {
            receive(k, comm.process_at_rank(r as i32));
        }
        for s in sends {
            s.wait();
        }
    })
}

/// Sends `out[k]` to `ranks[k]` and returns what each of them sent, in the same order.
fn swap(comm: &SimpleCommunicator, ranks: &[usize], out: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let mut got = Vec::with_capacity(ranks.len());
    swap_with(comm, ranks, out, |_, p| got.push(p.matched_probe_with_tag(TAG).matched_receive_vec::<f64>().0));
    got
}

/// [`swap`] with the sizes known: each of `into` receives exactly its
/// length from the same neighbour (no probe, no allocation).
fn swap_into(comm: &SimpleCommunicator, ranks: &[usize], out: &[Vec<f64>], into: &mut [Vec<f64>]) {
    swap_with(comm, ranks, out, |k, p| {
        let b = &mut into[k];
        let got = p.receive_into_with_tag(&mut b[..], TAG).count(f64::equivalent_datatype()) as usize;
        assert_eq!(got, b.len(), "rank {} sent {got} numbers for {} expected", ranks[k], b.len());
    });
}

/// System of `SubstepSet::Exchange`: the ranks agree whether a build is
/// due; then either the ghosts are refreshed or the grains regrouped.
pub fn exchange(world: &mut World) {
    let t0 = Instant::now();
    let comm = self::world();
    let nb = *world.resource::<NeighbourState>();
    let asked = nb.force_rebuild || world.resource::<DemParams>().rebuild_every_step;
    let mut agreed = [0.0f64; 2];
    comm.all_reduce_into(&[nb.max_reach_frac2, asked as u8 as f64][..], &mut agreed[..], SystemOperation::max());
    let build_s = if agreed[1] > 0.0 || agreed[0] > 1.0 {
        regroup(world, &comm)
    } else {
        refresh_ghosts(world, &comm);
        0.0
    };
    let mut d = world.resource_mut::<Decomposition>();
    d.stats.seconds += t0.elapsed().as_secs_f64() - build_s;
    d.stats.build_seconds += build_s;
}

/// The ghosts' positions, velocities and spins from their owners.
fn refresh_ghosts(world: &mut World, comm: &SimpleCommunicator) {
    world.resource_scope(|world, mut d: Mut<Decomposition>| {
        let mut store = world.resource_mut::<GrainStore>();
        let Decomposition { neighbours, send, recv, send_buf, recv_buf, .. } = &mut *d;
        for (b, idx) in send_buf.iter_mut().zip(send.iter()) {
            b.clear();
            for &k in idx {
                let k = k as usize;
                let (p, v) = (store.pos[k], store.vel[k]);
                b.extend_from_slice(&[p.x, p.y, v.x, v.y, store.omega[k]]);
            }
        }
        for (b, idx) in recv_buf.iter_mut().zip(recv.iter()) {
            b.resize(FWD * idx.len(), 0.0);
        }
        swap_into(comm, neighbours, send_buf, recv_buf);
        for (buf, idx) in recv_buf.iter().zip(recv.iter()) {
            for (c, &k) in buf.chunks_exact(FWD).zip(idx) {
                let k = k as usize;
                store.pos[k] = DVec2::new(c[0], c[1]);
                store.vel[k] = DVec2::new(c[2], c[3]);
                store.omega[k] = c[4];
            }
        }
    });
}

/// Appends grain `k`'s state to `out`: id, position, velocity, spin, radius,
/// inverse mass and inertia, mass, force, torque, wall history, contacts,
/// fluid force and torque (0 without a gridded gas).
fn pack_grain(s: &GrainStore, k: usize, out: &mut Vec<f64>) {
    let (ff, ft) = if s.fluid_force.is_empty() { (DVec2::ZERO, 0.0) } else { (s.fluid_force[k], s.fluid_torque[k]) };
    out.extend_from_slice(&[
        s.id[k] as f64,
        s.pos[k].x,
        s.pos[k].y,
        s.vel[k].x,
        s.vel[k].y,
        s.omega[k],
        s.radius[k],
        s.inv_mass[k],
        s.inv_inertia[k],
        s.mass[k],
        s.force[k].x,
        s.force[k].y,
        s.torque[k],
        s.wall_shear[k],
        s.contacts[k] as f64,
        ff.x,
        ff.y,
        ft,
    ]);
}

/// Appends a grain packed by [`pack_grain`] to the store (no entity yet).
fn push_grain(s: &mut GrainStore, c: &[f64], ghost: bool, with_fluid: bool) {
    let GrainStore {
        entity,
        id,
        pos,
        vel,
        omega,
        radius,
        inv_mass,
        inv_inertia,
        mass,
        force,
        torque,
        wall_shear,
        contacts,
        pos_at_build,
        inv_reach2,
        fluid_force,
        fluid_torque,
        ghost: is_ghost,
        wall_reach_end,
    } = s;
    // Set anew by the build that follows every regrouping.
    *wall_reach_end = None;
    // The fluid columns exist once the first gas step filled them.
    let with_fluid = with_fluid && fluid_force.len() == id.len();
    entity.push(Entity::PLACEHOLDER);
    id.push(c[0] as u32);
    pos.push(DVec2::new(c[1], c[2]));
    vel.push(DVec2::new(c[3], c[4]));
    omega.push(c[5]);
    radius.push(c[6]);
    inv_mass.push(c[7]);
    inv_inertia.push(c[8]);
    mass.push(c[9]);
    force.push(DVec2::new(c[10], c[11]));
    torque.push(c[12]);
    wall_shear.push(c[13]);
    contacts.push(c[14] as u16);
    // Set anew by the build that follows every regrouping.
    pos_at_build.push(DVec2::new(c[1], c[2]));
    inv_reach2.push(0.0);
    if with_fluid {
        fluid_force.push(DVec2::new(c[15], c[16]));
        fluid_torque.push(c[17]);
    }
    is_ghost.push(ghost);
}

/// Keeps the grains with `keep[k]`, in order.
fn retain_grains(s: &mut GrainStore, keep: &[bool]) {
    fn retain<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
        if v.is_empty() {
            return; // an optional column
        }
        let mut k = 0;
        v.retain(|_| {
            k += 1;
            keep[k - 1]
        });
    }
    let GrainStore {
        entity,
        id,
        pos,
        vel,
        omega,
        radius,
        inv_mass,
        inv_inertia,
        mass,
        force,
        torque,
        wall_shear,
        contacts,
        pos_at_build,
        inv_reach2,
        fluid_force,
        fluid_torque,
        ghost,
        wall_reach_end,
    } = s;
    *wall_reach_end = None; // set anew by the build that follows
    retain(entity, keep);
    retain(id, keep);
    retain(pos, keep);
    retain(vel, keep);
    retain(omega, keep);
    retain(radius, keep);
    retain(inv_mass, keep);
    retain(inv_inertia, keep);
    retain(mass, keep);
    retain(force, keep);
    retain(torque, keep);
    retain(wall_shear, keep);
    retain(contacts, keep);
    retain(pos_at_build, keep);
    retain(inv_reach2, keep);
    retain(fluid_force, keep);
    retain(fluid_torque, keep);
    retain(ghost, keep);
}

/// A hasher for pairs of grain ids (a multiply and a fold: the map is
/// rebuilt at every regrouping, and SipHash was most of its cost).
#[derive(Default)]
struct PairHasher(u64);
impl std::hash::Hasher for PairHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    fn write_u32(&mut self, x: u32) {
        self.write_u64(x as u64);
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(29) ^ x).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    }
}
type PairMap = HashMap<(u32, u32), f64, std::hash::BuildHasherDefault<PairHasher>>;

/// At a build: drops the ghosts, sends the grains that left the slab to
/// their new ranks (with their pairs' history), exchanges the new ghosts and
/// builds the pair list. Pairs of two grains that stay take their history
/// from the last list as in a run without MPI; pairs with a grain new to the
/// store (an arrival or a ghost) take it by grain ids from `history`: the
/// pairs this rank had with its ghosts and leaving grains, and those the
/// arrivals brought. Returns the build's wall time [s].
fn regroup(world: &mut World, comm: &SimpleCommunicator) -> f64 {
    let mut d = world.remove_resource::<Decomposition>().expect("a decomposed run has its Decomposition");
    let mut store = world.remove_resource::<GrainStore>().expect("the run has its store");
    let mut pairs = world.remove_resource::<PairList>().expect("the run has its pair list");
    let nbrs = d.neighbours.clone();
    let slot_of = |r: usize| nbrs.iter().position(|&q| q == r);
    let n = store.len();
    // Where each own grain goes (None: it stays).
    let dest: Vec<Option<usize>> = (0..n)
        .map(|k| {
            let to = d.slabs.owner_of(store.pos[k].x);
            (!store.ghost[k] && to != d.slabs.rank).then_some(to)
        })
        .collect();

    // The history of the pairs with a ghost or a leaving grain and at least
    // one grain of this rank's (right for those, module docs).
    let mut history = PairMap::default();
    {
        let p = pairs.parts();
        for q in 0..p.i.len() {
            let (a, b) = (p.i[q] as usize, p.j[q] as usize);
            let (ga, gb) = (store.ghost[a], store.ghost[b]);
            let moves = ga || gb || dest[a].is_some() || dest[b].is_some();
            if p.shear[q] != 0.0 && moves && !(ga && gb) {
                history.insert((store.id[a], store.id[b]), p.shear[q]);
            }
        }
    }

    // Grains that left: packed for their new rank, their entities gone.
    let mut out: Vec<Vec<f64>> = vec![vec![0.0]; nbrs.len()];
    let mut leaving: HashMap<u32, usize> = HashMap::new();
    let mut keep = vec![true; n];
    for (k, kept) in keep.iter_mut().enumerate() {
        if store.ghost[k] {
            *kept = false;
        } else if let Some(to) = dest[k] {
            let slot = slot_of(to).unwrap_or_else(|| {
                panic!(
                    "grain {} at x = {} m moved from rank {} to rank {to}, past a neighbour, within one build",
                    store.id[k], store.pos[k].x, d.slabs.rank
                )
            });
            pack_grain(&store, k, &mut out[slot]);
            out[slot][0] += 1.0;
            leaving.insert(store.id[k], slot);
            *kept = false;
            world.despawn(store.entity[k]);
        }
    }
    // Their pairs' history goes with them: after the grains, (id, id, shear) triples.
    for (&(a, b), &s) in &history {
        let (sa, sb) = (leaving.get(&a).copied(), leaving.get(&b).copied());
        for slot in [sa, sb.filter(|&x| Some(x) != sa)].into_iter().flatten() {
            out[slot].extend_from_slice(&[a as f64, b as f64, s]);
        }
    }
    // Each remaining entry's index at the last build; arrivals and ghosts are new.
    let mut origin: Vec<u32> = (0..n as u32).filter(|&k| keep[k as usize]).collect();
    retain_grains(&mut store, &keep);
    for buf in swap(comm, &nbrs, &out) {
        let m = buf[0] as usize;
        let (grains, triples) = buf[1..].split_at(m * REC);
        for c in grains.chunks_exact(REC) {
            push_grain(&mut store, c, false, d.fluid_columns);
            origin.push(sys::neighbour::NEW_ENTRY);
            let k = store.len() - 1;
            crate::sim::spawn_grain(world, &mut store, k, d.density_kg_m3);
        }
        for t in triples.chunks_exact(3) {
            history.insert((t[0] as u32, t[1] as u32), t[2]);
        }
        d.stats.arrived += m as u64;
    }

    // The ghost width: twice the largest radius plus reach of any grain,
    // the reach as the build will set it.
    let (params, dt) = (world.resource::<DemParams>().clone(), world.resource::<TimeSteps>().particle_step_s);
    let s0 = 0.5 * params.skin_m;
    let cap = (4.0 * d.r_max_m).max(s0);
    let local = (0..store.len())
        .map(|k| store.radius[k] + (store.vel[k].length() * dt * params.adaptive_skin_steps).clamp(s0, cap))
        .fold(0.0, f64::max);
    let mut reach = 0.0;
    comm.all_reduce_into(&local, &mut reach, SystemOperation::max());
    let width = 2.0 * reach * (1.0 + 1e-9);

    // The new ghosts: this rank's grains near each edge, to the rank across it.
    let (lo, hi) = d.slabs.edges();
    let (left, right) = d.slabs.left_right();
    let mut sent = vec![Vec::new(); nbrs.len()];
    let mut out: Vec<Vec<f64>> = vec![Vec::new(); nbrs.len()];
    for (slot, &r) in nbrs.iter().enumerate() {
        for k in 0..store.len() {
            let x = store.pos[k].x;
            if (r == left && x - lo < width) || (r == right && hi - x < width) {
                pack_grain(&store, k, &mut out[slot]);
                sent[slot].push(k as u32);
            }
        }
    }
    let mut received = Vec::with_capacity(nbrs.len());
    for buf in swap(comm, &nbrs, &out) {
        let mut at = Vec::with_capacity(buf.len() / REC);
        for c in buf.chunks_exact(REC) {
            at.push(store.len() as u32);
            push_grain(&mut store, c, true, d.fluid_columns);
            origin.push(sys::neighbour::NEW_ENTRY);
        }
        received.push(at);
    }

    // The build, then the history of the pairs with a new entry, by ids.
    let opts = world.resource::<NeighbourState>().build;
    let t_build = Instant::now();
    let perm = sys::neighbour::rebuild_from(&mut store, &mut pairs, &params, dt, opts, Some(&origin));
    let build_s = t_build.elapsed().as_secs_f64();
    {
        let st = pairs.state_mut();
        for q in 0..st.i.len() {
            let (a, b) = (st.i[q] as usize, st.j[q] as usize);
            if origin[perm[a] as usize] == sys::neighbour::NEW_ENTRY
                || origin[perm[b] as usize] == sys::neighbour::NEW_ENTRY
            {
                let (ia, ib) = (store.id[a], store.id[b]);
                st.shear[q] = history.get(&(ia, ib)).or_else(|| history.get(&(ib, ia))).copied().unwrap_or(0.0);
            }
        }
    }
    // Ghosts are left out of the drift's rebuild test: their owners test them.
    let GrainStore { inv_reach2, ghost, .. } = &mut store;
    for (r, &g) in inv_reach2.iter_mut().zip(ghost.iter()) {
        if g {
            *r = 0.0;
        }
    }
    // The ghost lists in the new order.
    let mut inv = vec![0u32; perm.len()];
    for (k, &o) in perm.iter().enumerate() {
        inv[o as usize] = k as u32;
    }
    let map = |v: &Vec<u32>| v.iter().map(|&k| inv[k as usize]).collect::<Vec<u32>>();
    d.send = sent.iter().map(map).collect();
    d.recv = received.iter().map(map).collect();
    d.stats.ghosts = d.recv.iter().map(|l| l.len() as u64).sum();
    d.stats.regroups += 1;
    // Built: the Bin set's build has nothing to do.
    let mut nb = world.resource_mut::<NeighbourState>();
    (nb.force_rebuild, nb.max_reach_frac2) = (false, 0.0);
    world.insert_resource(store);
    world.insert_resource(pairs);
    world.insert_resource(d);
    build_s
}

/// System of `SubstepSet::Agree`: when a state went non-finite on any rank,
/// every rank records a failure at this step (the others' names that rank),
/// so that all stop together instead of waiting for each other.
pub fn agree_health(world: &mut World) {
    let clock = *world.resource::<Clock>();
    let mut health = world.resource_mut::<sys::check::Health>();
    let mine = health.failure.is_some() as u8 as f64;
    let mut any = 0.0;
    self::world().all_reduce_into(&mine, &mut any, SystemOperation::max());
    if any > 0.0 && health.failure.is_none() {
        health.failure = Some(sys::check::NonFinite {
            step: clock.step,
            time_s: clock.time_s,
            grain_id: u32::MAX,
            quantity: "state",
            value: f64::NAN,
            detail: "a grain of another MPI rank went non-finite in this step (that rank's error names it)".into(),
        });
    }
}

/// Each rank's `value`, in rank order, on rank 0 (`None` on the others).
pub fn gather_json(value: &serde_json::Value) -> Option<Vec<serde_json::Value>> {
    let comm = world();
    let bytes = serde_json::to_vec(value).expect("a JSON value serialises");
    if comm.rank() != 0 {
        comm.process_at_rank(0).send_with_tag(&bytes[..], TAG + 2);
        return None;
    }
    let mut all = vec![value.clone()];
    for r in 1..comm.size() {
        let (buf, _) = comm.process_at_rank(r).receive_vec_with_tag::<u8>(TAG + 2);
        all.push(serde_json::from_slice(&buf).expect("a rank sent JSON"));
    }
    Some(all)
}

/// The state of every grain of the bed, by id, on rank 0 (`None` on the
/// others): each rank's own grains, gathered.
pub fn gather_snapshot(sim: &mut Simulation) -> Option<Vec<GrainState>> {
    let comm = world();
    let mine = sim.snapshot();
    let flat: Vec<f64> = mine
        .iter()
        .flat_map(|g| [g.id as f64, g.pos.x, g.pos.y, g.vel.x, g.vel.y, g.omega, g.diameter_m, g.fixed as u8 as f64])
        .collect();
    if comm.rank() != 0 {
        comm.process_at_rank(0).send_with_tag(&flat[..], TAG + 1);
        return None;
    }
    let mut all = mine;
    for r in 1..comm.size() {
        let (buf, _) = comm.process_at_rank(r).receive_vec_with_tag::<f64>(TAG + 1);
        all.extend(buf.chunks_exact(8).map(|c| GrainState {
            id: c[0] as u32,
            pos: DVec2::new(c[1], c[2]),
            vel: DVec2::new(c[3], c[4]),
            omega: c[5],
            diameter_m: c[6],
            fixed: c[7] != 0.0,
        }));
    }
    all.sort_by_key(|g| g.id);
    Some(all)
}

/// This rank's exchange counters.
pub fn stats(sim: &Simulation) -> ExchangeStats {
    sim.world.resource::<Decomposition>().stats
}
