//! Beds split over MPI ranks: a spatial decomposition along x, the wind
//! direction, in which the box is periodic (cargo feature `mpi`).
//!
//! Rank r of N owns the grains whose centre lies in its slab
//! `[r W/N, (r+1) W/N)` of the width W ([`Slabs`]), and holds copies
//! (*ghosts*) of its neighbours' grains within the ghost width of the
//! facing edges. Two systems of the particle step do the work
//! (`SubstepSet::Exchange` before the pair-list build, `SubstepSet::Adopt`
//! after it):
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
//!   grains and ghosts, and after it the new pairs take their history by
//!   grain ids.
//!
//! Why the numbers do not depend on the number of ranks: ghosts keep the
//! position their owner has (inside `[0, W)`), so a ghost sits in the cell it
//! has in the whole bed and the kernels' minimum image takes care of the
//! seam; the build bins on the whole bed's cells and orders a cell's grains
//! by id ([`BuildOptions`]), so a rank's store is a subsequence of the whole
//! bed's, each owned grain has the same pairs in the same order, and its
//! forces are summed in the same order. A pair that two ranks both evaluate
//! gets the same numbers on both. So a decomposed run gives the same
//! trajectories, bit for bit, on any number of ranks (one included); it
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
//! The slabs have equal widths. A bed is uneven along x only as far as the
//! saltation is, so the grains per rank differ by the airborne share's
//! unevenness (a few per cent in a steady state); the slowest rank sets the pace.

use std::collections::HashMap;
use std::time::Instant;

use bevy_ecs::prelude::*;
use mpi::collective::SystemOperation;
use mpi::point_to_point::MatchedReceiveVec;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use saltecs_components::*;
use saltecs_systems as sys;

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

    /// The ranks to the left and right across the periodic seam, distinct
    /// and other than this one: none with one rank, one with two.
    pub fn neighbours(&self) -> Vec<usize> {
        let n = self.ranks;
        let (left, right) = ((self.rank + n - 1) % n, (self.rank + 1) % n);
        match n {
            1 => vec![],
            2 => vec![left],
            _ => vec![left, right],
        }
    }
}

/// What a rank sends or receives in an exchange, and what it has counted.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ExchangeStats {
    /// Wall time in the exchange systems, packing and waiting included [s].
    pub seconds: f64,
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
    /// Store indices of the grains each neighbour holds as ghosts, in the
    /// order sent ([`Slabs::neighbours`] order).
    send: Vec<Vec<u32>>,
    /// Store indices of the ghosts from each neighbour, in the order it sends them.
    recv: Vec<Vec<u32>>,
    /// From a regrouping to the build after it.
    pending: Option<Pending>,
    pub stats: ExchangeStats,
}

/// What a regrouping leaves for [`adopt`]: the ids sent to and received from
/// each neighbour, and the pairs' tangential history [m] by (first, second) grain id.
#[derive(Debug)]
struct Pending {
    sent_ids: Vec<Vec<u32>>,
    recv_ids: Vec<Vec<u32>>,
    history: HashMap<(u32, u32), f64>,
}

/// The decomposition's systems, in the particle step around the build.
pub struct Decomposed;
impl sys::Plugin for Decomposed {
    fn build(&self, s: &mut sys::Schedules) {
        s.substep.add_systems((exchange.in_set(sys::SubstepSet::Exchange), adopt.in_set(sys::SubstepSet::Adopt)));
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

/// Waits for every rank.
pub fn barrier() {
    world().barrier();
}

/// The sum of `x` over the ranks, on every rank.
pub fn sum_over_ranks(x: f64) -> f64 {
    let mut all = 0.0;
    world().all_reduce_into(&x, &mut all, SystemOperation::sum());
    all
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
    if s.physics.gas.is_gridded() {
        return Err(format!(
            "physics.gas = {:?} is not split over MPI ranks yet: run it on one rank, or use None or LogProfile",
            s.physics.gas
        ));
    }
    let slabs = Slabs { ranks, rank, width_m: s.domain.width_m };
    let r_max = grains.iter().map(|g| 0.5 * g.diameter_m).fold(0.0, f64::max);
    let skin = s.neighbour.skin_fraction * s.grains.diameter_m;
    let need = max_ghost_width_m(r_max, skin);
    let slab = s.domain.width_m / ranks as f64;
    if ranks > 1 && slab < need {
        return Err(format!(
            "domain.width_m = {} m over {ranks} ranks gives slabs of {slab:.3e} m, below the ghost width {need:.3e} m \
             (2 x (largest radius + 4 radii)): use at most {} ranks",
            s.domain.width_m,
            ((s.domain.width_m / need).floor() as usize).max(1)
        ));
    }
    let mine: Vec<GrainState> =
        grains.iter().filter(|g| slabs.owner_of(g.pos.x.rem_euclid(s.domain.width_m)) == rank).cloned().collect();
    let density = s.grains.density_kg_m3;
    Simulation::new_with(scene, &mine, threads, &[&Decomposed], |world| {
        let n = world.resource::<GrainStore>().len();
        world.resource_mut::<GrainStore>().ghost = vec![false; n];
        world.resource_mut::<NeighbourState>().build = BuildOptions { ties_by_id: true, r_max_m: r_max };
        world.insert_resource(Decomposition {
            slabs,
            r_max_m: r_max,
            density_kg_m3: density,
            fluid_columns: s.physics.gas.is_gridded(),
            send: Vec::new(),
            recv: Vec::new(),
            pending: None,
            stats: ExchangeStats::default(),
        });
    })
}

/// Sends `out[k]` to `ranks[k]` and returns what each of them sent, in the same order.
fn swap(comm: &SimpleCommunicator, ranks: &[usize], out: &[Vec<f64>]) -> Vec<Vec<f64>> {
    mpi::request::scope(|scope| {
        let sends: Vec<_> = ranks
            .iter()
            .zip(out)
            .map(|(&r, b)| comm.process_at_rank(r as i32).immediate_send_with_tag(scope, &b[..], TAG))
            .collect();
        let got = ranks
            .iter()
            .map(|&r| comm.process_at_rank(r as i32).matched_probe_with_tag(TAG).matched_receive_vec::<f64>().0)
            .collect();
        for s in sends {
            s.wait();
        }
        got
    })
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
    if agreed[1] > 0.0 || agreed[0] > 1.0 {
        regroup(world, &comm);
        world.resource_mut::<NeighbourState>().force_rebuild = true;
    } else {
        refresh_ghosts(world, &comm);
    }
    world.resource_mut::<Decomposition>().stats.seconds += t0.elapsed().as_secs_f64();
}

/// The ghosts' positions, velocities and spins from their owners.
fn refresh_ghosts(world: &mut World, comm: &SimpleCommunicator) {
    world.resource_scope(|world, d: Mut<Decomposition>| {
        let mut store = world.resource_mut::<GrainStore>();
        let out: Vec<Vec<f64>> = d
            .send
            .iter()
            .map(|idx| {
                let mut b = Vec::with_capacity(FWD * idx.len());
                for &k in idx {
                    let k = k as usize;
                    let (p, v) = (store.pos[k], store.vel[k]);
                    b.extend_from_slice(&[p.x, p.y, v.x, v.y, store.omega[k]]);
                }
                b
            })
            .collect();
        let got = swap(comm, &d.slabs.neighbours(), &out);
        for (buf, idx) in got.iter().zip(&d.recv) {
            assert_eq!(buf.len(), FWD * idx.len(), "a neighbour sent {} numbers for {} ghosts", buf.len(), idx.len());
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
    } = s;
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
    } = s;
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

/// At a build: drops the ghosts, sends the grains that left the slab to
/// their new ranks (with their pairs' history), and exchanges the new ghosts.
fn regroup(world: &mut World, comm: &SimpleCommunicator) {
    let mut d = world.remove_resource::<Decomposition>().expect("a decomposed run has its Decomposition");
    let mut store = world.remove_resource::<GrainStore>().expect("the run has its store");
    let nbrs = d.slabs.neighbours();
    let slot_of = |r: usize| nbrs.iter().position(|&q| q == r);

    // The history of the pairs with a grain of this rank's, by grain ids
    // (right for those, module docs); the new list takes it in `adopt`.
    let mut history = HashMap::new();
    {
        let mut pairs = world.resource_mut::<PairList>();
        let p = pairs.parts();
        for q in 0..p.i.len() {
            let (a, b) = (p.i[q] as usize, p.j[q] as usize);
            if p.shear[q] != 0.0 && !(store.ghost[a] && store.ghost[b]) {
                history.insert((store.id[a], store.id[b]), p.shear[q]);
            }
        }
        let builds = pairs.builds;
        *pairs = PairList::default();
        pairs.builds = builds;
    }

    // Grains that left: packed for their new rank, their entities gone.
    let n = store.len();
    let mut out: Vec<Vec<f64>> = vec![vec![0.0]; nbrs.len()];
    let mut leaving: HashMap<u32, usize> = HashMap::new();
    let mut keep = vec![true; n];
    for (k, kept) in keep.iter_mut().enumerate() {
        if store.ghost[k] {
            *kept = false;
            continue;
        }
        let to = d.slabs.owner_of(store.pos[k].x);
        if to != d.slabs.rank {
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
    retain_grains(&mut store, &keep);
    for buf in swap(comm, &nbrs, &out) {
        let m = buf[0] as usize;
        let (grains, triples) = buf[1..].split_at(m * REC);
        for c in grains.chunks_exact(REC) {
            push_grain(&mut store, c, false, d.fluid_columns);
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
    let (left, right) = ((d.slabs.rank + d.slabs.ranks - 1) % d.slabs.ranks, (d.slabs.rank + 1) % d.slabs.ranks);
    let mut sent_ids = vec![Vec::new(); nbrs.len()];
    let mut out: Vec<Vec<f64>> = vec![Vec::new(); nbrs.len()];
    for (slot, &r) in nbrs.iter().enumerate() {
        for k in 0..store.len() {
            let x = store.pos[k].x;
            if (r == left && x - lo < width) || (r == right && hi - x < width) {
                pack_grain(&store, k, &mut out[slot]);
                sent_ids[slot].push(store.id[k]);
            }
        }
    }
    let mut recv_ids = Vec::with_capacity(nbrs.len());
    let mut ghosts = 0;
    for buf in swap(comm, &nbrs, &out) {
        let mut ids = Vec::with_capacity(buf.len() / REC);
        for c in buf.chunks_exact(REC) {
            push_grain(&mut store, c, true, d.fluid_columns);
            ids.push(c[0] as u32);
        }
        ghosts += ids.len() as u64;
        recv_ids.push(ids);
    }
    d.stats.ghosts = ghosts;
    d.stats.regroups += 1;
    d.pending = Some(Pending { sent_ids, recv_ids, history });
    world.insert_resource(store);
    world.insert_resource(d);
}

/// System of `SubstepSet::Adopt`: after a regrouping's build, the new pairs
/// take their history by grain ids, the ghosts are left out of the
/// drift's rebuild test (their owners test them), and the ghost lists are
/// mapped to the new store order.
pub fn adopt(world: &mut World) {
    let t0 = Instant::now();
    let Some(p) = world.resource_mut::<Decomposition>().pending.take() else {
        return;
    };
    world.resource_scope(|world, mut store: Mut<GrainStore>| {
        let index: HashMap<u32, u32> = store.id.iter().enumerate().map(|(k, &id)| (id, k as u32)).collect();
        {
            let mut pairs = world.resource_mut::<PairList>();
            let st = pairs.state_mut();
            for q in 0..st.i.len() {
                let (a, b) = (store.id[st.i[q] as usize], store.id[st.j[q] as usize]);
                st.shear[q] = p.history.get(&(a, b)).or_else(|| p.history.get(&(b, a))).copied().unwrap_or(0.0);
            }
        }
        let GrainStore { inv_reach2, ghost, .. } = &mut *store;
        for (r, &g) in inv_reach2.iter_mut().zip(ghost.iter()) {
            if g {
                *r = 0.0;
            }
        }
        let map = |ids: &[u32]| ids.iter().map(|id| index[id]).collect::<Vec<u32>>();
        let mut d = world.resource_mut::<Decomposition>();
        d.send = p.sent_ids.iter().map(|v| map(v)).collect();
        d.recv = p.recv_ids.iter().map(|v| map(v)).collect();
        d.stats.seconds += t0.elapsed().as_secs_f64();
    });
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

/// The grains of all ranks together (a sum over ranks).
pub fn total_grains(sim: &Simulation) -> u64 {
    let store = sim.world.resource::<GrainStore>();
    let mine = store.ghost.iter().filter(|&&g| !g).count() as u64;
    let mut all = 0u64;
    world().all_reduce_into(&mine, &mut all, SystemOperation::sum());
    all
}

/// This rank's exchange counters.
pub fn stats(sim: &Simulation) -> ExchangeStats {
    sim.world.resource::<Decomposition>().stats
}
