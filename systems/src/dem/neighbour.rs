//! Neighbour-cell binning and the half pair list (a Verlet list with a skin).
//!
//! At each build the grains are sorted by cell, so that every array of the
//! [`GrainStore`] is in cell order and a pair's two grains sit close in
//! memory. Contact history (the tangential spring) is carried across builds
//! by store index, not by the stable ids: each new pair maps its two grains
//! back to their indices at the last build through the build's permutation
//! `perm` (new index -> old index) and takes the history of the old pair
//! between them, found in the old list's pairs of either grain (none: 0).
//! The store's order changes only at a build, so those are the old list's
//! indices.
//!
//! Each grain has a *reach* `s_i`: half the skin, or, for a fast grain, the
//! distance it covers in `adaptive_skin_steps` steps at its build speed
//! (capped at two diameters). A pair is listed when its gap is below
//! `s_a + s_b`, and the list is rebuilt as soon as any grain has moved more
//! than its own reach: a pair's gap shrinks by at most `s_a + s_b` before
//! that, so no contact is missed. With one reach for all this is the usual
//! "rebuild at half the skin"; the per-grain reach keeps saltating grains at
//! 10 m/s (a skin crossed in two steps) from forcing a rebuild every step.
//! Slow grains pair through the forward half-stencil of cells sized for them;
//! a fast grain searches the cells within its radius plus the largest radius
//! plus twice its reach, for the slow grains and for the fast ones that reach
//! less far (each fast pair is listed by its faster grain).

use bevy_ecs::prelude::*;
use glam::DVec2;
use saltecs_components::*;
use std::mem::MaybeUninit;

use crate::par::{Slots, owned_pieces, split_at_bounds};

/// Grains per parallel task of the pair-list build.
const BUILD_CHUNK: usize = 1024;

/// Grains per task of the pair search ([`list_pairs`]): the build's largest
/// part, whose tasks are uneven (denser lower in the bed); in tasks of
/// [`BUILD_CHUNK`], about 90 us each on the agitated bed, the last one was
/// a long wait for the other thread.
const LIST_CHUNK: usize = 256;

/// The binning grid: square-ish cells of at least one diameter plus skin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellGrid {
    pub nx: usize,
    pub ny: usize,
    /// Cell width [m] (width / nx).
    pub cell_w: f64,
    /// Cell height [m].
    pub cell_h: f64,
}

impl CellGrid {
    /// Cells of at least `2 r_max + skin` across, periodic in x with at least 3
    /// columns (so that the forward stencil never counts a pair twice).
    pub fn new(width_m: f64, height_m: f64, r_max: f64, skin: f64) -> CellGrid {
        let min = 2.0 * r_max + skin;
        let nx = ((width_m / min).floor() as usize).max(3);
        let ny = ((height_m / min).floor() as usize).max(1);
        CellGrid { nx, ny, cell_w: width_m / nx as f64, cell_h: height_m / ny as f64 }
    }

    /// Sort key of cell (column `cx`, row `cy`): row-major, `cy nx + cx`.
    #[inline]
    pub fn key(&self, (cx, cy): (u32, u32)) -> u64 {
        cy as u64 * self.nx as u64 + cx as u64
    }

    /// Cell of a position (y clamped into the grid).
    #[inline]
    pub fn cell_of(&self, p: DVec2) -> (usize, usize) {
        let cx = ((p.x / self.cell_w) as isize).clamp(0, self.nx as isize - 1) as usize;
        let cy = ((p.y / self.cell_h) as isize).clamp(0, self.ny as isize - 1) as usize;
        (cx, cy)
    }
}

/// Applies the permutation `perm` (new index -> old index) to an array
/// (serially: the build permutes its arrays two groups at a time).
fn permute<T: Copy>(v: &mut Vec<T>, perm: &[u32]) {
    if v.is_empty() {
        return; // an optional array (e.g. fluid forces without gas)
    }
    let out: Vec<T> = perm.iter().map(|&o| v[o as usize]).collect();
    *v = out;
}

/// The permutation (new index -> old index) that sorts `keys`, stable: a
/// least-significant-digit radix sort, 11 bits a pass (two passes for up to
/// 4 million cells). It gives the order of sorting (key, index) pairs, which
/// it replaced: a comparison sort of the packed pairs was the largest serial
/// part of a build (137 us of ~730 for the agitated bed's 8030 grains).
fn radix_sort_by_key(keys: &[u32]) -> Vec<u32> {
    radix_sort_from(keys, None)
}

/// Entries per part of the radix sort's parallel passes (fewer: one part,
/// the serial sort).
const SORT_PART: usize = 2048;

/// The stable sort by key of `from` (indices into `keys`, all of them, in
/// some order; None: `0..n`): ties keep their order in `from`. In parts of
/// about [`SORT_PART`] entries, two to four a thread (below a quarter part
/// a thread: one part), and one on one thread ([`radix_sort_in_parts`]);
/// the order is the same for any number of parts. Two a thread at least,
/// so that the peer's 8000 keys are handed out (three parts on two threads
/// would be a plain loop).
fn radix_sort_from(keys: &[u32], from: Option<&[u32]>) -> Vec<u32> {
    let (n, threads) = (keys.len(), rayon::current_num_threads());
    let parts = if threads > 1 && n >= 2 * threads * SORT_PART / 4 {
        (n / SORT_PART).clamp(2 * threads, 4 * threads)
    } else {
        1
    };
    radix_sort_in_parts(keys, from, parts)
}

/// [`radix_sort_from`] with each pass over `parts` contiguous parts of the
/// entries: each part counts its digits (in parallel), each digit's places
/// are handed out part after part (serially, 2^digit bits x parts), and
/// each part moves its entries to its places (in parallel, into disjoint
/// places). Each entry carries its key beside its index, so that a pass
/// reads the digits in order, not through the index. The first pass makes
/// the entries from `keys` and `from` as it reads them, and the last writes
/// the indices alone: made and unpacked in serial passes of their own, they
/// cost the agitated bed's builds 6-8 us each (of 49-54 on two threads).
/// Stable for any `parts`: a digit's entries keep their order within a
/// part, and the parts theirs. The parts give little on two threads (one
/// part there was as fast as four): a part's run of one digit is about 8
/// entries, one cache line, which the next part's run shares: the cores
/// probably pass those lines to and fro (not measured).
fn radix_sort_in_parts(keys: &[u32], from: Option<&[u32]>, parts: usize) -> Vec<u32> {
    const MAX_BITS: u32 = 11;
    /// The entry's digit at `shift`; a function of its arguments, since a
    /// closure over the pass's shift was not inlined into the loops.
    #[inline(always)]
    fn digit(e: u64, shift: u32, mask: u64) -> usize {
        ((e >> shift) & mask) as usize
    }
    /// Each digit's count among the entries `read(a..b)`.
    #[inline(always)]
    fn count(a: usize, b: usize, read: impl Fn(usize) -> u64, shift: u32, mask: u64) -> Vec<u32> {
        let mut count = vec![0u32; mask as usize + 1];
        for k in a..b {
            count[digit(read(k), shift, mask)] += 1;
        }
        count
    }
    /// The entries `read(a..b)` to their places (`start`: each digit's next).
    #[inline(always)]
    fn place(
        a: usize,
        b: usize,
        read: impl Fn(usize) -> u64,
        mut start: Vec<u32>,
        shift: u32,
        mask: u64,
        put: impl Fn(usize, u64),
    ) {
        for k in a..b {
            let e = read(k);
            let d = digit(e, shift, mask);
            put(start[d] as usize, e);
            start[d] += 1;
        }
    }
    let n = keys.len();
    assert!(from.is_none_or(|f| f.len() == n), "every key sorted once");
    let top = keys.iter().copied().max().unwrap_or(0);
    let bits = u32::BITS - top.leading_zeros();
    // As few passes as 11-bit digits need, the bits split evenly between
    // them (two passes of 8 bits for the peer's 16-bit keys, not 11 and 5).
    let passes = bits.div_ceil(MAX_BITS);
    if passes == 0 {
        // Every key 0: the order stays.
        return from.map_or_else(|| (0..n as u32).collect(), <[u32]>::to_vec);
    }
    let digit_bits = bits.div_ceil(passes);
    let mask = (1u64 << digit_bits) - 1;
    let len = n.div_ceil(parts.max(1)).max(1);
    let bounds = |q: usize| (q * len, ((q + 1) * len).min(n));
    let part_list = || (0..n.div_ceil(len)).collect::<Vec<usize>>();
    // Key in the high half, index in the low half: the first pass's entry k.
    let first = |k: usize| {
        let o = from.map_or(k as u32, |f| f[k]);
        (keys[o as usize] as u64) << 32 | o as u64
    };
    let (mut entries, mut next): (Vec<u64>, Vec<u64>) = (Vec::new(), Vec::new());
    let mut sorted: Vec<u32> = Vec::with_capacity(n);
    for pass in 0..passes {
        let shift = 32 + pass * digit_bits;
        let (is_first, is_last) = (pass == 0, pass + 1 == passes);
        let mut starts: Vec<Vec<u32>> = owned_pieces(part_list(), |_, q| {
            let (a, b) = bounds(q);
            if is_first { count(a, b, first, shift, mask) } else { count(a, b, |k| entries[k], shift, mask) }
        });
        let mut sum = 0;
        for d in 0..=mask as usize {
            for part in starts.iter_mut() {
                (part[d], sum) = (sum, sum + part[d]);
            }
        }
        if !is_last {
            // Written in full below (no zeroing first: a serial pass).
            next.reserve_exact(n.saturating_sub(next.len()));
        }
        // Each pass's output, written by every part at its own places.
        let (to_next, to_sorted) = (Slots(next.as_mut_ptr()), Slots(sorted.as_mut_ptr()));
        owned_pieces(starts.into_iter().enumerate().collect(), |_, (q, start)| {
            let (a, b) = bounds(q);
            // SAFETY: this part's entries of digit d go to start[d].. (its
            // count of them), which the hand-out above gave to no other
            // part; the places are 0..n in all, within the capacity of
            // `next` (reserved above) and of `sorted`. Both outlive the pass.
            let put_next = |at: usize, e: u64| unsafe { to_next.put(at, e) };
            let put_sorted = |at: usize, e: u64| unsafe { to_sorted.put(at, e as u32) };
            match (is_first, is_last) {
                (true, true) => place(a, b, first, start, shift, mask, put_sorted),
                (true, false) => place(a, b, first, start, shift, mask, put_next),
                (false, true) => place(a, b, |k| entries[k], start, shift, mask, put_sorted),
                (false, false) => place(a, b, |k| entries[k], start, shift, mask, put_next),
            }
        });
        if !is_last {
            // SAFETY: the pass wrote each of the places 0..n once (above).
            unsafe { next.set_len(n) };
        }
        std::mem::swap(&mut entries, &mut next);
    }
    // SAFETY: the last pass wrote each of the places 0..n once (above).
    unsafe { sorted.set_len(n) };
    sorted
}

/// The grains' cells in sorted order and the tables the pair search looks
/// cells up in (only occupied cells are stored, so a tall, mostly empty
/// domain costs nothing).
struct CellTables {
    /// (column, row) of each grain, sorted.
    cells: Vec<(u32, u32)>,
    /// Each grain's reach [m] (module docs) and whether it is above the slow one.
    reach: Vec<f64>,
    fast: Vec<bool>,
    /// Occupied cells: their keys and where their grains start (one more: n).
    occ_key: Vec<u64>,
    occ_start: Vec<u32>,
    /// Where each row's occupied cells sit in `occ_key`.
    row_occ: Vec<(u32, u32)>,
    /// Per row, where its column -> occupied-cell table starts in `dense` (u32::MAX: none).
    dense_base: Vec<u32>,
    dense: Vec<u32>,
    /// Occupied-cell index of each grain's cell.
    occ_of: Vec<u32>,
}

impl CellTables {
    fn new(grid: &CellGrid, cells: Vec<(u32, u32)>, reach: Vec<f64>, fast: Vec<bool>) -> CellTables {
        let n = cells.len();
        let keys: Vec<u64> = cells.iter().map(|&c| grid.key(c)).collect();
        let mut occ_key: Vec<u64> = Vec::new();
        let mut occ_start: Vec<u32> = Vec::new();
        let mut row_occ = vec![(0u32, 0u32); grid.ny];
        for (k, &key) in keys.iter().enumerate() {
            if occ_key.last() != Some(&key) {
                let r = &mut row_occ[cells[k].1 as usize];
                let o = occ_key.len() as u32;
                if r.1 == r.0 {
                    r.0 = o;
                }
                r.1 = o + 1;
                occ_key.push(key);
                occ_start.push(k as u32);
            }
        }
        occ_start.push(n as u32);
        // Rows with at least a quarter of their cells occupied (the bed, where
        // about one cell in three is empty) get a table column -> occupied-cell
        // index; a binary search there (a handful of mispredicted branches per
        // lookup, four lookups per grain) was a quarter of the build on the
        // agitated bed. Sparser rows (the air) keep the binary search.
        let mut dense_base = vec![u32::MAX; grid.ny];
        let mut dense: Vec<u32> = Vec::new();
        for (cy, &(lo, hi)) in row_occ.iter().enumerate() {
            if 4 * (hi - lo) as usize >= grid.nx {
                dense_base[cy] = dense.len() as u32;
                let row0 = (cy * grid.nx) as u64;
                let mut o = lo;
                for x in 0..=grid.nx as u64 {
                    while o < hi && occ_key[o as usize] < row0 + x {
                        o += 1;
                    }
                    dense.push(o);
                }
            }
        }
        let mut occ_of = vec![0u32; n];
        for a in 1..n {
            occ_of[a] = occ_of[a - 1] + (keys[a] != keys[a - 1]) as u32;
        }
        CellTables { cells, reach, fast, occ_key, occ_start, row_occ, dense_base, dense, occ_of }
    }
}

/// Sorts the grains by cell and rebuilds the half pair list, carrying the
/// tangential history of pairs that survive. Deterministic: the sort is stable
/// and pairs are generated in a fixed order.
pub fn rebuild(store: &mut GrainStore, pairs: &mut PairList, p: &DemParams, dt_s: f64) {
    rebuild_from(store, pairs, p, dt_s, BuildOptions::default(), None);
}

/// Entry of a store that the last build did not see (see [`rebuild_from`]).
pub const NEW_ENTRY: u32 = u32::MAX;

/// [`rebuild`] with the options of a store that holds part of the bed
/// ([`BuildOptions`]: the order of a cell's grains, the bed's largest
/// radius), and, for a store whose entries changed since the last build (an
/// MPI rank's, after grains left and arrived), `origin[k]`: entry k's index
/// at the last build, or [`NEW_ENTRY`] (the pairs of new entries start
/// without history; the caller gives them theirs). Returns the build's
/// permutation (new index -> index before the build).
pub fn rebuild_from(
    store: &mut GrainStore,
    pairs: &mut PairList,
    p: &DemParams,
    dt_s: f64,
    opts: BuildOptions,
    origin: Option<&[u32]>,
) -> Vec<u32> {
    if !crate::par::Lever::BuildTeam.is_on() && crate::par::leads_team() {
        // The benchmark's lever off: the same build with rayon's queues.
        return crate::par::outside_team(|| rebuild_from(store, pairs, p, dt_s, opts, origin));
    }
    let n = store.len();
    let r_max = crate::largest(&store.radius, opts.r_max_m);
    let grid = CellGrid::new(p.width_m, p.height_m, r_max, p.skin_m);
    // Reach of each grain (module docs); fixed grains never move.
    let s0 = 0.5 * p.skin_m;
    let s_cap = 4.0 * r_max;
    let reach_of = |v: DVec2| (v.length() * dt_s * p.adaptive_skin_steps).clamp(s0, s_cap.max(s0));
    // Per grain, in parallel: the serial front of a build is time the other
    // threads wait. The reach, the cell and its key in one pass, one hand-out
    // (three were three starts and ends of a few microseconds each, and the
    // reach alone ran slower on two threads than on one).
    // Keys only where they fit in a u32 (the radix sort's); a domain of more
    // cells sorts by the packed key itself (`sort_by_cell`).
    let few_cells = ((grid.nx * grid.ny) as u64) < 1 << 32;
    let mut reach = vec![0.0f64; n];
    let mut cells = vec![(0u32, 0u32); n];
    let mut keys = vec![0u32; n];
    let (pos, vel) = (&store.pos, &store.vel);
    let pieces: Vec<_> =
        reach.chunks_mut(BUILD_CHUNK).zip(cells.chunks_mut(BUILD_CHUNK)).zip(keys.chunks_mut(BUILD_CHUNK)).collect();
    owned_pieces(pieces, |c, ((reach, cells), keys)| {
        let base = c * BUILD_CHUNK;
        for (k, ((r, cell), key)) in reach.iter_mut().zip(cells.iter_mut()).zip(keys.iter_mut()).enumerate() {
            *r = reach_of(vel[base + k]);
            let (cx, cy) = grid.cell_of(pos[base + k]);
            *cell = (cx as u32, cy as u32);
            if few_cells {
                *key = grid.key(*cell) as u32;
            }
        }
    });
    let (perm, tables) =
        sort_by_cell(store, &grid, &reach, cells, few_cells.then_some(&keys[..]), s0, opts.part_of_bed);
    mark_wall_reach(store, &tables.reach);

    let (old, builds) = std::mem::take(pairs).into_parts();
    let search =
        PairSearch { grid, tables: &tables, pos: &store.pos, radius: &store.radius, width_m: p.width_m, r_max };
    let mut new = list_pairs(&search);
    // The history (parallel) and the CSR by second grain (serial) side by side.
    let back: Vec<u32>;
    let to_old = match origin {
        None => &perm,
        Some(o) => {
            back = perm.iter().map(|&k| o[k as usize]).collect();
            &back
        }
    };
    let (shear, (second, second_pairs)) = history_and_by_second(&old, to_old, &new.i, &new.j, n);
    (new.shear, new.second, new.second_pairs) = (shear, second, second_pairs);
    // The old list's force array, resized: the pair kernel writes every entry
    // before anything reads one, and a fresh zeroed array was 6% of a build.
    let np = new.i.len();
    new.force = old.force;
    new.force.resize(np, PairForce::default());
    // SAFETY: the list is well formed by construction: `first` counts each
    // grain's pairs in grain order, with that grain as `i` and a store index
    // as `j`; `second` and `second_pairs` count and list every pair once by
    // its `j`; every per-pair array has `np` entries (checked in debug builds).
    *pairs = unsafe { PairList::from_parts_unchecked(new, builds + 1) };
    perm
}

/// Sets `store.wall_reach_end` from the sorted grains' `reach` [m]: one past
/// the last grain whose gap to the bottom wall (y = 0) is below its reach.
/// A grain after it cannot touch the wall before the next build (it moves
/// less than its reach), so its wall history is zero now, as the wall pass
/// would have set it this step, and stays zero.
fn mark_wall_reach(store: &mut GrainStore, reach: &[f64]) {
    let GrainStore { pos, radius, wall_shear, wall_reach_end, .. } = store;
    let can_touch = |k: usize| pos[k].y - radius[k] < reach[k];
    let end = (0..pos.len()).rev().find(|&k| can_touch(k)).map_or(0, |k| k + 1);
    wall_shear[end..].fill(0.0);
    *wall_reach_end = Some(end);
}

/// Sorts every array of the store by cell (stable), so that a pair's grains
/// sit close in memory, and makes the cell tables of the sorted grains from
/// their cells and `reach` [m] (store order before the sort; a grain is fast
/// above `s0` [m]). Sets `inv_reach2` [1/m^2] and `pos_at_build` for the
/// drift check. `old_cells` and `keys` are each grain's cell and its key
/// before the sort (`keys` None where the cells are too many for a u32: a
/// comparison sort then). `by_id`: a cell's grains in id order (else in their order
/// before the sort). Returns the permutation (new index -> old index), which
/// [`carry_history`] maps the new pairs back through.
fn sort_by_cell(
    store: &mut GrainStore,
    grid: &CellGrid,
    reach: &[f64],
    old_cells: Vec<(u32, u32)>,
    keys: Option<&[u32]>,
    s0: f64,
    by_id: bool,
) -> (Vec<u32>, CellTables) {
    let n = store.len();
    // Sort by cell, stable (grains keep their order within a cell, and a bed
    // that barely moved is nearly sorted already, which the sort exploits).
    // Only occupied cells are stored, so a tall, mostly empty domain costs nothing.
    // Each grain's cell (column, row) is kept beside its key: the pair search
    // works with rows and columns.
    let perm: Vec<u32> = if let Some(keys) = keys {
        if by_id {
            // By id, then stably by cell: (cell, id), the same relative
            // order for any subset of the bed.
            radix_sort_from(keys, Some(&radix_sort_by_key(&store.id)))
        } else {
            radix_sort_by_key(keys)
        }
    } else if by_id {
        let mut perm: Vec<u32> = (0..n as u32).collect();
        perm.sort_by_key(|&k| (grid.key(old_cells[k as usize]), store.id[k as usize]));
        perm
    } else {
        // More cells than a u32 counts (a domain of kilometres): the plain stable sort.
        let mut perm: Vec<u32> = (0..n as u32).collect();
        perm.sort_by_key(|&k| grid.key(old_cells[k as usize]));
        perm
    };
    // Every array, by name: a new one fails to compile until it is permuted here.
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
        fluid_force,
        fluid_torque,
        inv_reach2,
        ghost,
        wall_reach_end: _, // set after the sort, from the sorted reach (`mark_wall_reach`)
    } = store;
    // The cell tables (serial scans) on one side of a join, the permutation of
    // the arrays on the other: about the same work each (before, the tables and
    // the reach ran alone after the permutes, ~15% of a build by the timers).
    let (tables, ()) = crate::par::join(
        || {
            let cells: Vec<(u32, u32)> = perm.iter().map(|&o| old_cells[o as usize]).collect();
            let reach: Vec<f64> = perm.iter().map(|&o| reach[o as usize]).collect();
            // What the drift checks each step against: (displacement / reach)^2 > 1.
            *inv_reach2 = reach.iter().map(|s| 1.0 / (s * s)).collect();
            let fast: Vec<bool> = reach.iter().map(|&s| s > s0).collect();
            CellTables::new(grid, cells, reach, fast)
        },
        || {
            permute(entity, &perm);
            permute(id, &perm);
            permute(pos, &perm);
            permute(vel, &perm);
            permute(omega, &perm);
            permute(radius, &perm);
            permute(inv_mass, &perm);
            permute(inv_inertia, &perm);
            permute(mass, &perm);
            permute(force, &perm);
            permute(torque, &perm);
            permute(wall_shear, &perm);
            permute(contacts, &perm);
            permute(fluid_force, &perm);
            permute(fluid_torque, &perm);
            permute(ghost, &perm);
            pos_at_build.clone_from(pos);
        },
    );
    (perm, tables)
}

/// What the pair search of one build reads: the grid, the sorted grains'
/// cell tables, positions [m] and radii [m], the domain's width [m]
/// (periodic in x) and the largest radius [m].
struct PairSearch<'a> {
    grid: CellGrid,
    tables: &'a CellTables,
    pos: &'a [DVec2],
    radius: &'a [f64],
    width_m: f64,
    r_max: f64,
}

impl PairSearch<'_> {
    /// Occupied-cell index of the first cell of row `cy` at column >= x (or
    /// the row's end): the dense rows' table, or a binary search in a sparse row.
    #[inline]
    fn occ_at(&self, cy: usize, x: usize) -> usize {
        let CellTables { occ_key, row_occ, dense_base, dense, .. } = self.tables;
        let base = dense_base[cy];
        if base != u32::MAX {
            dense[base as usize + x] as usize
        } else {
            let (lo, hi) = (row_occ[cy].0 as usize, row_occ[cy].1 as usize);
            let key = (cy * self.grid.nx + x) as u64;
            lo + occ_key[lo..hi].partition_point(|&k| k < key)
        }
    }

    /// Grains of the cell in row `cy`, column `cx` (empty if it has none).
    #[inline]
    fn range_of(&self, cy: usize, cx: usize) -> (usize, usize) {
        let CellTables { occ_key, occ_start, .. } = self.tables;
        let key = (cy * self.grid.nx + cx) as u64;
        let o = self.occ_at(cy, cx);
        if o < occ_key.len() && occ_key[o] == key { (occ_start[o] as usize, occ_start[o + 1] as usize) } else { (0, 0) }
    }

    /// Grains of the occupied cells of row `cy` with columns in `x0..=x1` (no wrap).
    #[inline]
    fn row_span(&self, cy: usize, x0: usize, x1: usize) -> (usize, usize) {
        let CellTables { occ_start, row_occ, .. } = self.tables;
        let (lo, hi) =
            (self.occ_at(cy, x0), if x1 + 1 < self.grid.nx { self.occ_at(cy, x1 + 1) } else { row_occ[cy].1 as usize });
        if row_occ[cy].1 == row_occ[cy].0 {
            return (0, 0);
        }
        (occ_start[lo] as usize, occ_start[hi] as usize)
    }

    /// Appends to `js` the second grains of the pairs (a, b) listed for grain
    /// a, in a fixed order: those whose gap is below the two grains' reaches.
    fn pairs_of(&self, a: usize, js: &mut Vec<u32>) {
        let PairSearch { grid, pos, radius, width_m, r_max, .. } = *self;
        let CellTables { cells, reach, fast, occ_start, occ_of, .. } = self.tables;
        let (cx, cy) = (cells[a].0 as usize, cells[a].1 as usize);
        let (pa, ra, sa) = (pos[a], radius[a], reach[a]);
        let mut consider = |b: usize| {
            let mut d = pos[b] - pa;
            d.x = crate::min_image_x(d.x, width_m);
            let cut = ra + radius[b] + sa + reach[b];
            // Branch-free: the candidate is written and kept only if listed
            // (two in five on the agitated bed, in no pattern a branch predictor can learn).
            if js.len() == js.capacity() {
                js.reserve(256);
            }
            let len = js.len();
            // SAFETY: len < capacity (just ensured), and u32 needs no drop.
            unsafe {
                js.as_mut_ptr().add(len).write(b as u32);
                js.set_len(len + (d.length_squared() < cut * cut) as usize);
            }
        };
        if !fast[a] {
            // Slow-slow pairs through the forward half-stencil (own cell after
            // us, east, and the three above); a fast partner finds us.
            let east = if cx + 1 == grid.nx { 0 } else { cx + 1 };
            let west = if cx == 0 { grid.nx - 1 } else { cx - 1 };
            let mut stencil = [self.range_of(cy, east), (0, 0), (0, 0), (0, 0)];
            if cy + 1 < grid.ny {
                stencil[1] = self.range_of(cy + 1, west);
                stencil[2] = self.range_of(cy + 1, cx);
                stencil[3] = self.range_of(cy + 1, east);
            }
            for b in (a + 1)..occ_start[occ_of[a] as usize + 1] as usize {
                if !fast[b] {
                    consider(b);
                }
            }
            for &(lo, hi) in &stencil {
                for b in lo..hi {
                    if !fast[b] {
                        consider(b);
                    }
                }
            }
        } else {
            // Every slow grain within reach, and the fast ones that reach less
            // far than we do (equal reach: the later ones), so each fast pair
            // is listed once, by its faster grain. So the search needs only our
            // own reach twice, not the fastest grain's (which had every fast
            // grain search as far as the fastest one).
            let range = ra + r_max + 2.0 * sa;
            let (ncx, ncy) = ((range / grid.cell_w).ceil() as usize, (range / grid.cell_h).ceil() as usize);
            for y in cy.saturating_sub(ncy)..(cy + ncy + 1).min(grid.ny) {
                // The columns within reach, split in two where they wrap around the seam.
                let spans = if 2 * ncx + 1 >= grid.nx {
                    [self.row_span(y, 0, grid.nx - 1), (0, 0)]
                } else if cx >= ncx && cx + ncx < grid.nx {
                    [self.row_span(y, cx - ncx, cx + ncx), (0, 0)]
                } else if cx < ncx {
                    [self.row_span(y, 0, cx + ncx), self.row_span(y, grid.nx + cx - ncx, grid.nx - 1)]
                } else {
                    [self.row_span(y, cx - ncx, grid.nx - 1), self.row_span(y, 0, cx + ncx - grid.nx)]
                };
                for &(lo, hi) in &spans {
                    for b in lo..hi {
                        if b != a && (!fast[b] || reach[b] < sa || (reach[b] == sa && b > a)) {
                            consider(b);
                        }
                    }
                }
            }
        }
    }
}

/// The new half pair list's CSR by first grain (`first`, `i`, `j`; the other
/// arrays empty): own cell (later grains only) and the forward half of the 8
/// neighbours for slow grains, a wider search for fast ones
/// ([`PairSearch::pairs_of`]). Chunks of grains in parallel, then copied
/// into the list in parallel at their places in grain order: the same list
/// for any thread count.
fn list_pairs(search: &PairSearch) -> PairParts {
    let n = search.pos.len();
    // Each chunk's second grains, collected branch-free, and where each of
    // its grains' pairs end (the first grain is the grain itself).
    let chunks: Vec<(Vec<u32>, Vec<u32>)> = owned_pieces((0..n.div_ceil(LIST_CHUNK)).collect(), |_, c| {
        let mut js = Vec::new();
        let mut ends = Vec::with_capacity(LIST_CHUNK);
        for a in c * LIST_CHUNK..((c + 1) * LIST_CHUNK).min(n) {
            search.pairs_of(a, &mut js);
            ends.push(js.len() as u32);
        }
        (js, ends)
    });
    // Where each chunk's pairs start in the list (and the total after the last).
    let ends_at = chunks.iter().scan(0, |s, (js, _)| {
        *s += js.len();
        Some(*s)
    });
    let at: Vec<usize> = std::iter::once(0).chain(ends_at).collect();
    let total = at[chunks.len()];
    let (mut i, mut j, mut first) = (Vec::with_capacity(total), Vec::with_capacity(total), Vec::with_capacity(n + 1));
    first.push(0);
    // Each chunk's places in the three arrays, written by one task each.
    let grains_at = (0..=chunks.len()).map(|c| (c * LIST_CHUNK).min(n));
    let places: Vec<_> = chunks
        .iter()
        .zip(&at)
        .zip(split_at_bounds(&mut i.spare_capacity_mut()[..total], at.iter().copied()))
        .zip(split_at_bounds(&mut j.spare_capacity_mut()[..total], at.iter().copied()))
        .zip(split_at_bounds(&mut first.spare_capacity_mut()[..n], grains_at))
        .enumerate()
        .collect();
    owned_pieces(places, |_, (c, (((((js, ends), &base), pi), pj), pf))| {
        let (a0, base) = (c * LIST_CHUNK, base as u32);
        let mut start = 0;
        for (k, &end) in ends.iter().enumerate() {
            for x in &mut pi[start as usize..end as usize] {
                x.write((a0 + k) as u32);
            }
            pf[k].write(base + end);
            start = end;
        }
        for (x, &b) in pj.iter_mut().zip(js) {
            x.write(b);
        }
    });
    // SAFETY: the chunks' places cover `0..total` of `i` and `j` and `1..=n`
    // of `first` (their lengths sum to those), and each task wrote every
    // place it was given.
    unsafe {
        i.set_len(total);
        j.set_len(total);
        first.set_len(n + 1);
    }
    PairParts { i, j, first, ..PairParts::default() }
}

/// Writes into `out` the tangential history [m] of each new pair (`ni`, `nj`, new store
/// indices, as long as `out`): its two grains mapped back to their indices at the last build
/// through `perm` (new index -> old index, [`NEW_ENTRY`]: none), and the pair looked up among the
/// old pairs of those two grains (a handful each); 0 for a pair that is new.
/// The scalar needs no sign change when the pair's orientation flips: n, t
/// and the relative velocity all flip, so the displacement along t is the
/// same number.
fn carry_history(old: &PairParts, perm: &[u32], ni: &[u32], nj: &[u32], out: &mut [MaybeUninit<f64>]) {
    if old.shear.is_empty() {
        out.fill(MaybeUninit::new(0.0));
        return;
    }
    for (q, x) in out.iter_mut().enumerate() {
        let (oa, ob) = (perm[ni[q] as usize], perm[nj[q] as usize]);
        if oa == NEW_ENTRY || ob == NEW_ENTRY {
            x.write(0.0); // an entry the last build did not see
            continue;
        }
        let (oa, ob) = (oa as usize, ob as usize);
        let find = |from: usize, to: usize| {
            (old.first[from] as usize..old.first[from + 1] as usize)
                .find(|&r| old.j[r] as usize == to)
                .map(|r| old.shear[r])
        };
        x.write(find(oa, ob).or_else(|| find(ob, oa)).unwrap_or(0.0));
    }
}

/// Pairs per piece of [`history_and_by_second`]'s history.
const HISTORY_CHUNK: usize = 1024;

/// The new pairs' history ([`carry_history`], in pieces) and their CSR by
/// second grain ([`by_second_grain`], serial) in one hand-out: the CSR is
/// the first piece, and the history's pieces follow it, so that the thread
/// that takes it does less of the history. Through rayon (a join of the
/// two, the history split by rayon within it) the section ran only 1.3-1.4x
/// faster on two threads than on one on the agitated bed.
fn history_and_by_second(
    old: &PairParts,
    perm: &[u32],
    ni: &[u32],
    nj: &[u32],
    n: usize,
) -> (Vec<f64>, (Vec<u32>, Vec<u32>)) {
    enum Piece<'a> {
        BySecond,
        History(usize, &'a mut [MaybeUninit<f64>]),
    }
    let np = ni.len();
    let mut shear: Vec<f64> = Vec::with_capacity(np);
    let mut pieces = vec![Piece::BySecond];
    let chunks = shear.spare_capacity_mut()[..np].chunks_mut(HISTORY_CHUNK);
    pieces.extend(chunks.enumerate().map(|(c, out)| Piece::History(c * HISTORY_CHUNK, out)));
    let csr = owned_pieces(pieces, |_, piece| match piece {
        Piece::BySecond => Some(by_second_grain(nj, n)),
        Piece::History(q0, out) => {
            let q1 = q0 + out.len();
            carry_history(old, perm, &ni[q0..q1], &nj[q0..q1], out);
            None
        }
    });
    // SAFETY: the history's pieces cover `0..np` and each wrote every place.
    unsafe { shear.set_len(np) };
    (shear, csr.into_iter().flatten().next().expect("the CSR is a piece"))
}

/// The CSR by second grain of pairs whose second grains are `nj`, over `n`
/// grains: `(second, second_pairs)`, the pairs of each grain in pair order,
/// for the kernels that gather a grain's forces as second grain.
fn by_second_grain(nj: &[u32], n: usize) -> (Vec<u32>, Vec<u32>) {
    let np = nj.len();
    let mut second = vec![0u32; n + 1];
    for &b in nj {
        second[b as usize + 1] += 1;
    }
    for k in 0..n {
        second[k + 1] += second[k];
    }
    let mut fill = second.clone();
    let mut second_pairs = vec![0u32; np];
    for (q, &b) in nj.iter().enumerate() {
        second_pairs[fill[b as usize] as usize] = q as u32;
        fill[b as usize] += 1;
    }
    (second, second_pairs)
}

/// System: rebuilds the pair list when any grain has moved more than its reach
/// since the last build (or every step, or when asked to). A store that is
/// an MPI rank's part of the bed is built by the rank exchange instead
/// ([`BuildOptions::part_of_bed`]).
pub fn rebuild_neighbours(
    mut store: ResMut<GrainStore>,
    mut pairs: ResMut<PairList>,
    params: Res<DemParams>,
    steps: Res<TimeSteps>,
    mut nb: ResMut<NeighbourState>,
) {
    if nb.build.part_of_bed {
        return;
    }
    if nb.force_rebuild || params.rebuild_every_step || nb.max_reach_frac2 > 1.0 {
        rebuild_from(&mut store, &mut pairs, &params, steps.particle_step_s, nb.build, None);
        nb.force_rebuild = false;
        nb.max_reach_frac2 = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radix_sort_gives_the_stable_order_of_the_keys() {
        // Many ties (the grains of one cell), keys needing one, two and three
        // passes, and an empty list.
        let mut x = 12345u64;
        let mut next = |m: u64| {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((x >> 33) % m) as u32
        };
        for (n, range) in [(0usize, 1u64), (1, 1), (500, 7), (3000, 2000), (3000, 1 << 21), (2000, 1 << 30)] {
            let keys: Vec<u32> = (0..n).map(|_| next(range)).collect();
            let mut want: Vec<u32> = (0..n as u32).collect();
            want.sort_by_key(|&k| keys[k as usize]); // stable
            assert_eq!(radix_sort_by_key(&keys), want, "{n} keys below {range}");
            // In parts, as on more threads or a larger bed: the same order.
            for parts in [2, 3, 7] {
                let got = radix_sort_in_parts(&keys, None, parts);
                assert_eq!(got, want, "{n} keys below {range} in {parts} parts");
            }
            // From an order that is not the identity (the cell sort by id):
            // ties keep their order in it.
            let mut from: Vec<u32> = (0..n as u32).rev().collect();
            from.rotate_left(n / 3);
            let mut want = from.clone();
            want.sort_by_key(|&k| keys[k as usize]);
            assert_eq!(radix_sort_from(&keys, Some(&from)), want, "{n} keys below {range} from another order");
            for parts in [2, 3, 7] {
                let got = radix_sort_in_parts(&keys, Some(&from), parts);
                assert_eq!(got, want, "{n} keys below {range} from another order in {parts} parts");
            }
        }
    }

    fn params() -> DemParams {
        DemParams { eta_n_s_m: 0.0, eta_t_n_s_m: 0.0, skin_m: 1e-4, ..DemParams::paper(0.01, 0.01) }
    }

    fn store(pos: &[DVec2]) -> GrainStore {
        crate::test_store(pos, 1.65e-4)
    }

    fn pairs_by_id(s: &GrainStore, p: &PairList) -> Vec<(u32, u32, f64)> {
        let p = p.parts();
        let mut v: Vec<_> = (0..p.i.len())
            .map(|q| {
                let (a, b) = (s.id[p.i[q] as usize], s.id[p.j[q] as usize]);
                (a.min(b), a.max(b), p.shear[q])
            })
            .collect();
        v.sort_by_key(|x| (x.0, x.1));
        v
    }

    #[test]
    fn finds_every_close_pair_once_including_across_the_seam() {
        let pos = [
            DVec2::new(0.0002, 0.005),
            DVec2::new(0.00055, 0.005), // near 0
            DVec2::new(0.0098, 0.005),  // near 0 across the seam
            DVec2::new(0.005, 0.005),   // alone
            DVec2::new(0.0002, 0.0054), // above 0
        ];
        let mut s = store(&pos);
        let mut p = PairList::default();
        rebuild(&mut s, &mut p, &params(), TimeSteps::PAPER_PARTICLE_STEP_S);
        let got: Vec<(u32, u32)> = pairs_by_id(&s, &p).iter().map(|x| (x.0, x.1)).collect();
        // Brute force with the minimum image.
        let mut want = Vec::new();
        for a in 0..5u32 {
            for b in a + 1..5 {
                let mut d = pos[b as usize] - pos[a as usize];
                d.x -= 0.01 * (d.x / 0.01).round();
                if d.length() < 3.3e-4 + 1e-4 {
                    want.push((a, b));
                }
            }
        }
        assert_eq!(got, want);
        assert!(want.contains(&(0, 2)), "the seam pair is found");
    }

    /// A list over many search tasks, built on two threads (the tasks'
    /// pairs copied into the list side by side): well formed, the one-thread
    /// list to the entry, and holding every touching pair (brute force over
    /// all pairs, with the minimum image).
    #[test]
    fn a_list_over_many_tasks_is_the_one_thread_list_and_holds_every_touching_pair() {
        let (base, p) = crate::test_lattice(40, 40, 1.65e-4, 99);
        assert!(base.len() > 4 * LIST_CHUNK, "several search tasks");
        let build = |threads: usize| {
            let (mut s, mut pairs) = (base.clone(), PairList::default());
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| rebuild(&mut s, &mut pairs, &p, TimeSteps::PAPER_PARTICLE_STEP_S));
            (s, pairs)
        };
        let (s1, one) = build(1);
        let (s2, two) = build(2);
        two.parts().check().expect("a well-formed list");
        let (a, b) = (one.parts(), two.parts());
        assert_eq!((&a.first, &a.i, &a.j), (&b.first, &b.i, &b.j), "the same list on one thread and two");
        assert_eq!(s1.id, s2.id);
        let listed: std::collections::HashSet<(u32, u32)> = pairs_by_id(&s2, &two).iter().map(|x| (x.0, x.1)).collect();
        let n = s2.len();
        let mut touching = 0;
        for x in 0..n {
            for y in x + 1..n {
                let mut d = s2.pos[y] - s2.pos[x];
                d.x = crate::min_image_x(d.x, p.width_m);
                if d.length() < s2.radius[x] + s2.radius[y] {
                    touching += 1;
                    let (ix, iy) = (s2.id[x], s2.id[y]);
                    assert!(listed.contains(&(ix.min(iy), ix.max(iy))), "touching pair {ix}-{iy} not listed");
                }
            }
        }
        assert!(touching > n, "the lattice should be in contact: {touching} touching pairs");
    }

    #[test]
    fn history_survives_a_rebuild_that_reorders_the_grains() {
        let pos = [DVec2::new(0.0002, 0.005), DVec2::new(0.0005, 0.005), DVec2::new(0.003, 0.002)];
        let mut s = store(&pos);
        let mut p = PairList::default();
        rebuild(&mut s, &mut p, &params(), TimeSteps::PAPER_PARTICLE_STEP_S);
        assert_eq!(p.len(), 1);
        p.state_mut().shear[0] = 1.25e-7;
        // Move the pair into other cells (reversing their order) and rebuild.
        for k in 0..3 {
            if s.id[k] == 0 {
                s.pos[k] = DVec2::new(0.0083, 0.008);
            } else if s.id[k] == 1 {
                s.pos[k] = DVec2::new(0.0080, 0.008);
            }
        }
        rebuild(&mut s, &mut p, &params(), TimeSteps::PAPER_PARTICLE_STEP_S);
        assert_eq!(pairs_by_id(&s, &p), vec![(0, 1, 1.25e-7)]);
    }

    /// The wall pass over the grains the build marked (`wall_reach_end`)
    /// gives what the pass over every grain gives, to the bit, while each
    /// grain has moved no more than its reach since the build (here: up to
    /// its whole reach straight down, the worst case), and grains past the
    /// mark start with zero history. Slow and fast grains (a fast grain's
    /// reach is longer), a few resting on the wall, the rest above it.
    #[test]
    fn the_wall_pass_over_the_marked_grains_is_the_pass_over_every_grain() {
        // A long look-ahead, so that the fast grains' reach is the cap (4 r),
        // more than a row of cells: some of them can reach the wall from the second row.
        let p = DemParams { adaptive_skin_steps: 1e4, ..params() };
        let (r, dt) = (1.65e-4, TimeSteps::PAPER_PARTICLE_STEP_S);
        let mut next = crate::test_unit(99);
        let pos: Vec<DVec2> = (0..600).map(|_| DVec2::new(0.01 * next(), r * (0.97 + 12.0 * next()))).collect();
        let mut s = store(&pos);
        for k in 0..s.len() {
            // Every fifth grain fast (0.5 to 2 m/s), the rest nearly at rest.
            let v = if k % 5 == 0 { 0.5 + 1.5 * next() } else { 0.001 * next() };
            s.vel[k] = DVec2::new(0.3 * v, -v);
            s.wall_shear[k] = if s.pos[k].y < r { 1e-8 } else { 3e-9 }; // stale history above the wall
        }
        let mut pairs = PairList::default();
        rebuild(&mut s, &mut pairs, &p, dt);
        let end = s.wall_reach_end.expect("the build marks the grains that can reach the wall");
        assert!(end > 0 && end < s.len() / 2, "{end} of {} grains can reach the wall", s.len());
        assert!(s.wall_shear[end..].iter().all(|&h| h == 0.0), "no history past the mark");
        for f in [0.0, 0.5, 1.0] {
            let mut cut = s.clone();
            for k in 0..cut.len() {
                cut.pos[k].y -= f * (1.0 / cut.inv_reach2[k].sqrt());
            }
            let mut all = cut.clone();
            all.wall_reach_end = None;
            let (a, b) = (crate::contact::wall_kernel(&mut cut, &p, dt), crate::contact::wall_kernel(&mut all, &p, dt));
            assert_eq!(a, b, "{f} of the reach down");
            assert!(a.0 > 0, "some grains touch the wall");
            assert_eq!((&cut.force, &cut.torque, &cut.wall_shear), (&all.force, &all.torque, &all.wall_shear));
        }
    }
}
