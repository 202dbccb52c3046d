//! Pieces of the grain arrays handed to the threads so that a thread works on
//! the same grains phase after phase, with work stealing at the edges.
//!
//! Rayon's own split hands a phase's chunks to whichever thread asks first,
//! so the grains that one core drifted are often summed on the other, and
//! their cache lines cross between the cores every phase. Here thread `t` of
//! `T` owns the pieces `[t C / T, (t + 1) C / T)` of every phase and takes
//! them from the front; a thread that has run out of its own takes the other
//! ranges' pieces from the back, so a thread that is held up (its core taken
//! by another process, or a heavier range) is helped and the phase still
//! ends when the work does. Each piece runs exactly once, and the results
//! come back in piece order, so a fold over them is the same for any thread
//! count and any schedule.

use std::cell::{Cell, UnsafeCell};
use std::sync::Mutex;
use std::sync::atomic::{AtomicI64, AtomicU64, AtomicUsize, Ordering};

/// Runs `f(c, piece)` for every piece `c` on the current rayon pool, each
/// thread first on its own range of pieces (above), and returns the results
/// in piece order. On one thread, or with fewer than two pieces a thread
/// (a piece of a few microseconds is not worth a hand-out), it is a plain loop.
pub fn owned_pieces<T: Send, R: Send>(pieces: Vec<T>, f: impl Fn(usize, T) -> R + Sync) -> Vec<R> {
    owned_pieces_weighted(pieces, |c| c as u64, f)
}

/// `rayon::join(a, b)` through the calling thread's team ([`Team`]) when
/// it leads one: a spinning worker takes `b` within a cache-line transfer,
/// and the caller, done with `a`, waits for it spinning. Through rayon, the
/// worker saw the job only at its next look at rayon's queues, and a
/// caller that finished first could fall asleep on the join's latch and
/// take tens of microseconds to wake: the build's join of its cell tables
/// and permutes took 14-44 us more than its longer side on the agitated
/// bed (two threads), 8-13 us through the team. Otherwise (no team, or one
/// thread) `rayon::join`.
pub fn join<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    let threads = rayon::current_num_threads();
    if threads < 2 {
        return (a(), b());
    }
    let (task_a, task_b) = (Mutex::new(Some(a)), Mutex::new(Some(b)));
    let (out_a, out_b) = (Mutex::new(None), Mutex::new(None));
    let next = AtomicUsize::new(0);
    // The first to come takes `a` (most often the caller, which opened the
    // job), the next `b`; any further spinner finds nothing.
    let work = || loop {
        match next.fetch_add(1, Ordering::Relaxed) {
            0 => {
                let f = task_a.lock().unwrap().take().expect("taken once");
                let r = f();
                *out_a.lock().unwrap() = Some(r);
            }
            1 => {
                let f = task_b.lock().unwrap().take().expect("taken once");
                let r = f();
                *out_b.lock().unwrap() = Some(r);
            }
            _ => break,
        }
    };
    if Team::run_on_current(threads, &work) {
        // Both ran: the team's close waits for every spinner in the job.
        return (inner(out_a, "the team ran both"), inner(out_b, "the team ran both"));
    }
    rayon::join(inner(task_a, "not run"), inner(task_b, "not run"))
}

/// The value left in `cell` by [`join`].
fn inner<T>(cell: Mutex<Option<T>>, what: &str) -> T {
    cell.into_inner().unwrap().expect(what)
}

/// Whether the calling thread leads a [`Team`] (inside [`with_workers_awake`]).
pub fn leads_team() -> bool {
    LED.with(|l| l.get().is_some())
}

/// Runs `f` as if the calling thread led no [`Team`]: its
/// [`owned_pieces`] and [`join`] go through rayon's queues (a benchmark's
/// [`Lever::BuildTeam`] off).
pub fn outside_team<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(Option<*const Team>);
    impl Drop for Restore {
        fn drop(&mut self) {
            LED.with(|l| l.set(self.0));
        }
    }
    let _restore = Restore(LED.with(|l| l.replace(None)));
    f()
}

/// Whether a pass of `count` pieces on `threads` threads runs as a plain
/// loop on the calling thread: on one thread, or with fewer than two pieces
/// a thread (a piece of a few microseconds is not worth a hand-out). One
/// test for the hand-out and for [`piece_layout`], which then weighs no
/// ranges.
fn plain_loop(count: usize, threads: usize) -> bool {
    threads <= 1 || count < 2 * threads
}

/// [`owned_pieces`] with the threads' ranges cut at equal shares of the
/// work, not of the pieces: `before(c)` is the work of the pieces before
/// `c`, for `c` in `0..=count` (nondecreasing, 0 at 0; `before(count)` is
/// the whole). A range of grains whose pairs are denser than the others'
/// then is no longer one thread's larger share, which the other would end
/// by stealing its pieces, their grains then crossing to its core.
pub fn owned_pieces_weighted<T: Send, R: Send>(
    pieces: Vec<T>,
    before: impl Fn(usize) -> u64,
    f: impl Fn(usize, T) -> R + Sync,
) -> Vec<R> {
    let (count, threads) = (pieces.len(), rayon::current_num_threads());
    if plain_loop(count, threads) {
        return pieces.into_iter().enumerate().map(|(c, p)| f(c, p)).collect();
    }
    owned_pieces_in_ranges(pieces, &range_cuts(count, threads, before), f)
}

/// The threads' ranges of [`owned_pieces_weighted`]: at equal work
/// (`before`), or at equal piece counts with [`Lever::Weights`] off.
fn range_cuts(count: usize, threads: usize, before: impl Fn(usize) -> u64) -> Vec<usize> {
    if Lever::Weights.is_on() {
        cuts_at_equal_work(count, threads, before)
    } else {
        (0..=threads).map(|t| t * count / threads).collect()
    }
}

/// [`owned_pieces`] with the threads' ranges given: thread `t` owns the
/// pieces `cuts[t]..cuts[t + 1]` (`cuts` has one more entry than the
/// pool's threads, from 0 to the piece count, nondecreasing). For a pass
/// whose pieces are cut to fit the ranges (smaller ones at a range's end).
pub fn owned_pieces_in_ranges<T: Send, R: Send>(
    pieces: Vec<T>,
    cuts: &[usize],
    f: impl Fn(usize, T) -> R + Sync,
) -> Vec<R> {
    pieces_in_ranges(pieces, cuts, None, f)
}

/// [`owned_pieces_in_ranges`], the items each thread took from the others'
/// ranges added to `tally` (a [`Layout`]'s passes).
fn pieces_in_ranges<T: Send, R: Send>(
    pieces: Vec<T>,
    cuts: &[usize],
    tally: Option<&Tally>,
    f: impl Fn(usize, T) -> R + Sync,
) -> Vec<R> {
    let (count, threads) = (pieces.len(), rayon::current_num_threads());
    if plain_loop(count, threads) {
        return pieces.into_iter().enumerate().map(|(c, p)| f(c, p)).collect();
    }
    // Each piece is moved out once, by whoever takes its index: no lock or
    // per-piece `Option`. A lock and an `Option` per piece and per result,
    // their collects, and the callers' piece lists grown from empty were
    // 3-4% of the leader's samples on the peer's beds (perf), time the
    // other threads wait; 1-2% since.
    let mut pieces = pieces;
    let slots = Slots(pieces.as_mut_ptr());
    // SAFETY: the pieces are read out through `slots` from here on; the
    // vector keeps its buffer and only frees it, and a piece not read before
    // a panic is leaked, never dropped twice.
    unsafe { pieces.set_len(0) };
    // SAFETY: c < count, and `indices_in_ranges` runs each index once.
    ranged(count, cuts, tally, |c| f(c, unsafe { slots.take(c) }))
}

/// [`owned_pieces_in_ranges`] over the indices `0..count` alone: `f(c)`
/// finds piece `c`'s items itself (a pass over arrays cut at known bounds,
/// [`SharedSlice`]), so that the leading thread does not first build a list of
/// the pieces' slices that the other threads then read from its cache
/// (the pair kernel's list was about 5 800 of the leader's instructions a
/// particle step on the agitated bed, its pieces' own cuts 650, callgrind).
pub fn indices_in_ranges<R: Send>(count: usize, cuts: &[usize], f: impl Fn(usize) -> R + Sync) -> Vec<R> {
    ranged(count, cuts, None, f)
}

/// The items of a [`Layout`]'s pieces that each thread took from the other
/// threads' ranges, kept in the layout for its next cut.
struct Tally<'a> {
    /// The pieces' first items (the layout's `starts`).
    starts: &'a [usize],
    /// Per range: its items run by other threads, less the items its own
    /// thread ran of the others' ranges.
    excess: &'a [AtomicI64],
    /// Passes run in ranges (not as a plain loop).
    passes: &'a AtomicU64,
}

/// [`indices_in_ranges`], the items taken from other ranges added to `tally`.
fn ranged<R: Send>(count: usize, cuts: &[usize], tally: Option<&Tally>, f: impl Fn(usize) -> R + Sync) -> Vec<R> {
    let threads = rayon::current_num_threads();
    if plain_loop(count, threads) {
        return (0..count).map(f).collect();
    }
    assert!(cuts.len() == threads + 1 && cuts[0] == 0 && cuts[threads] == count, "ranges over every piece");
    if let Some(t) = tally {
        assert_eq!(t.excess.len(), threads, "a tally for each range");
        t.passes.fetch_add(1, Ordering::Relaxed);
    }
    // Each result is written to its own place by whoever ran its index.
    let mut results: Vec<R> = Vec::with_capacity(count);
    let places = Slots(results.as_mut_ptr());
    let ranges: Vec<Range> = cuts.windows(2).map(|w| Range::new(w[0], w[1])).collect();
    let run = |c: usize| {
        let r = f(c);
        // SAFETY: c < count (the ranges cover `0..count`), and the ranges'
        // cursors hand out each index once, so result c is written once,
        // by one thread.
        unsafe { places.put(c, r) };
    };
    let work = || {
        let me = rayon::current_thread_index().unwrap_or(0) % threads;
        while let Some(c) = ranges[me].take_front() {
            run(c);
        }
        // Pieces taken from other threads' ranges, those below this one's and above.
        let mut across = [0u64; 2];
        for k in 1..threads {
            let o = (me + k) % threads;
            let mut items = 0;
            while let Some(c) = ranges[o].take_back() {
                run(c);
                across[(o > me) as usize] += 1;
                if let Some(t) = tally {
                    items += t.starts[c + 1] - t.starts[c];
                }
            }
            if let Some(t) = tally.filter(|_| items > 0) {
                t.excess[o].fetch_add(items as i64, Ordering::Relaxed);
                t.excess[me].fetch_sub(items as i64, Ordering::Relaxed);
            }
        }
        if HandOut::counting() {
            HAND_OUT_NS[FROM_LOWER].fetch_add(across[0], Ordering::Relaxed);
            HAND_OUT_NS[FROM_HIGHER].fetch_add(across[1], Ordering::Relaxed);
        }
    };
    if HandOut::counting() {
        HAND_OUT_NS[RANGED_PASSES].fetch_add(1, Ordering::Relaxed);
        HAND_OUT_NS[RANGED_PIECES].fetch_add(count as u64, Ordering::Relaxed);
    }
    // The calling thread's team, when all its other workers wait on it:
    // they see the job within a cache-line transfer. Otherwise one rayon job
    // per other thread; the calling thread works too, and a job that no
    // other thread picked up finds nothing left when the scope runs it here.
    if !Team::run_on_current(threads, &work) {
        rayon::scope(|s| {
            for _ in 1..threads {
                s.spawn(|_| work());
            }
            work();
        });
    }
    // SAFETY: both ways above return only when every index has run (the
    // leader emptied every range, and the team's close or the scope waited
    // for the indices the others took), so every result is written.
    unsafe { results.set_len(count) };
    results
}

/// Where [`owned_pieces_in_ranges`]'s threads read the pieces, and
/// [`indices_in_ranges`]'s (and the radix sort's parts) write the results,
/// by index.
pub(crate) struct Slots<T>(pub(crate) *mut T);

// SAFETY: each index's slot is read, or written, by one thread only (the
// ranges' cursors), so sharing the pointer moves a T to that thread and
// nothing more.
unsafe impl<T: Send> Sync for Slots<T> {}

impl<T> Slots<T> {
    /// Moves item `c` out. SAFETY: `c` is in bounds, and each `c` is taken once.
    unsafe fn take(&self, c: usize) -> T {
        unsafe { self.0.add(c).read() }
    }

    /// Writes item `c`. SAFETY: `c` is in bounds, and each `c` is put once.
    #[inline(always)]
    pub(crate) unsafe fn put(&self, c: usize, r: T) {
        unsafe { self.0.add(c).write(r) }
    }
}

/// A mutable array that a pass's pieces cut their own disjoint ranges from
/// by index, on any thread ([`indices_in_ranges`]).
pub struct SharedSlice<'a, T> {
    ptr: *mut T,
    len: usize,
    _array: std::marker::PhantomData<&'a mut [T]>,
}

// SAFETY: the ranges handed out are disjoint (`SharedSlice::range`'s
// contract), so each item is reached from one thread at a time, as through
// `&mut` slices sent to them.
unsafe impl<T: Send> Sync for SharedSlice<'_, T> {}

impl<'a, T> SharedSlice<'a, T> {
    pub fn new(v: &'a mut [T]) -> SharedSlice<'a, T> {
        SharedSlice { ptr: v.as_mut_ptr(), len: v.len(), _array: std::marker::PhantomData }
    }

    /// Items `a..b` (checked to be in the array).
    ///
    /// # Safety
    /// No other range of this array taken while `'a` lasts overlaps `a..b`:
    /// the pieces of one pass, each taken once, at nondecreasing bounds.
    #[allow(clippy::mut_from_ref)]
    pub unsafe fn range(&self, a: usize, b: usize) -> &'a mut [T] {
        assert!(a <= b && b <= self.len, "range {a}..{b} of an array of {}", self.len);
        // SAFETY: in bounds (above), and not aliased (the caller's contract).
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(a), b - a) }
    }
}

/// The pieces of a pass over `n` items and the threads' ranges of them, for
/// [`Layout::pieces`] and [`Layout::indices`]. The ranges are those
/// [`owned_pieces_weighted`] cuts from uniform pieces of `piece` items
/// (`before(c)`: the work before the `c`-th of them, as there), each start
/// then moved by `moves` (items; one a range, the first 0: a
/// [`LayoutCache`]'s correction from the last layout's passes,
/// [`Lever::Rebalance`]; empty for none). Each range's last `2 * piece`
/// items go in pieces of `end_piece` ([`Lever::EndPieces`]), so that a
/// phase ends at most a small piece after a thread ran out of work, not a
/// whole one. The pieces stay uniform on one thread, with too few pieces,
/// with the lever or [`Lever::Weights`] off, and below `whole_below` (items
/// whose fold depends on the pieces' shape: the fused pass's wall sums; `n`
/// keeps every piece whole, and no range start moves below it). Only for a
/// pass whose fold gives the same numbers for any pieces above
/// `whole_below` (a count, a maximum, sums of zeros).
pub fn piece_layout(
    n: usize,
    piece: usize,
    end_piece: usize,
    whole_below: usize,
    before: impl Fn(usize) -> u64,
    moves: &[i64],
) -> Layout {
    let (count, threads) = (n.div_ceil(piece), rayon::current_num_threads());
    let uniform = || (0..n).step_by(piece).chain([n]).collect();
    if plain_loop(count, threads) {
        // A plain loop in `owned_pieces_in_ranges`: no ranges to weigh (on
        // one thread this ran every step for nothing).
        return Layout::new(uniform(), (0..=threads).map(|t| t * count / threads).collect(), vec![0; threads]);
    }
    let cuts = range_cuts(count, threads, before);
    if !(Lever::EndPieces.is_on() && Lever::Weights.is_on()) {
        return Layout::new(uniform(), cuts, vec![0; threads]);
    }
    // The ranges' first items, moved; never below the whole pieces (where a
    // cut stays at its piece), and in order.
    let whole = whole_below.next_multiple_of(piece).min(n);
    let mut bounds: Vec<usize> = cuts.iter().map(|&c| (c * piece).min(n)).collect();
    let mut moved = vec![0i64; threads];
    if moves.len() == threads && Lever::Rebalance.is_on() {
        for t in 1..threads {
            let at = bounds[t];
            let to = (at as i64 + moves[t]).clamp(bounds[t - 1] as i64, bounds[t + 1] as i64) as usize;
            // Multiples of 8 items: whole cache lines of the f64 arrays.
            let to = if at < whole { at } else { (to / 8 * 8).max(whole).max(bounds[t - 1]) };
            (bounds[t], moved[t]) = (to, to as i64 - at as i64);
        }
    }
    let (mut starts, mut ranges) = (Vec::with_capacity(count + 8 * threads), vec![0]);
    for w in bounds.windows(2) {
        let (a, b) = (w[0], w[1]);
        let tail = b.saturating_sub(2 * piece).max(a).max(whole).min(b);
        starts.extend((a..tail).step_by(piece));
        starts.extend((tail..b).step_by(end_piece));
        ranges.push(starts.len());
    }
    starts.push(n);
    Layout::new(starts, ranges, moved)
}

/// A pass's pieces and the threads' ranges of them ([`piece_layout`]), and
/// how evenly its passes found the ranges' work: a thread that ran out of
/// its own range took pieces from the back of another's, and the items it
/// took, summed over the passes, move the ranges' ends at the next cut
/// ([`LayoutCache`]). The pairs a range is weighed by miss part of the
/// work: on the agitated bed, two threads took 3-10 of the other's pieces
/// (of 28 and 44) every pass of the pair kernel and of the fused pass,
/// mostly one way, which way changing from run to run (the fused pass's
/// wall grains are all in the lowest range). The pieces taken cross between
/// the cores, and back at the next pass; with the ranges moved, 1.1-1.3 a
/// pass were taken.
pub struct Layout {
    /// The pieces' first items, and `n` after the last.
    pub starts: Vec<usize>,
    /// The piece that starts each thread's range, and the piece count after the last.
    pub ranges: Vec<usize>,
    /// The items each range's start was moved by ([`piece_layout`]'s `moves`, as made).
    moved: Vec<i64>,
    /// Per range, over the passes run on the layout: its items run by
    /// other threads, less the items its own thread ran of others' ranges.
    excess: Vec<AtomicI64>,
    /// Passes run on the layout in ranges.
    passes: AtomicU64,
}

impl Layout {
    fn new(starts: Vec<usize>, ranges: Vec<usize>, moved: Vec<i64>) -> Layout {
        let excess = moved.iter().map(|_| AtomicI64::new(0)).collect();
        Layout { starts, ranges, moved, excess, passes: AtomicU64::new(0) }
    }

    /// The items each range's start was moved by from the cut at equal work.
    pub fn moved(&self) -> &[i64] {
        &self.moved
    }

    /// The pieces' count.
    pub fn count(&self) -> usize {
        self.starts.len() - 1
    }

    /// [`indices_in_ranges`] over the layout's pieces, counting what the threads took from each other.
    pub fn indices<R: Send>(&self, f: impl Fn(usize) -> R + Sync) -> Vec<R> {
        ranged(self.count(), &self.ranges, Some(&self.tally()), f)
    }

    /// [`owned_pieces_in_ranges`] over the layout's pieces (`pieces`, one
    /// each), counting what the threads took from each other.
    pub fn pieces<T: Send, R: Send>(&self, pieces: Vec<T>, f: impl Fn(usize, T) -> R + Sync) -> Vec<R> {
        assert_eq!(pieces.len(), self.count(), "one piece per piece of the layout");
        pieces_in_ranges(pieces, &self.ranges, Some(&self.tally()), f)
    }

    /// Where a pass's threads add what they took (a pass run in ranges).
    fn tally(&self) -> Tally<'_> {
        Tally { starts: &self.starts, excess: &self.excess, passes: &self.passes }
    }

    /// The moves of the ranges' starts for the next cut: each start moved
    /// again by half the items a pass took across it on average (the excess
    /// of the ranges below it), so that a change of the work's spread is
    /// followed within a few cuts without a cut's noise making the ends
    /// swing. The same moves where no pass ran in ranges.
    fn next_moves(&self) -> Vec<i64> {
        let passes = self.passes.load(Ordering::Relaxed);
        if passes == 0 {
            return self.moved.clone();
        }
        let mut below = 0i64;
        let mut moves = vec![0i64; self.moved.len()];
        for t in 1..moves.len() {
            below += self.excess[t - 1].load(Ordering::Relaxed);
            moves[t] = self.moved[t] - (below as f64 / passes as f64 / 2.0).round() as i64;
        }
        moves
    }
}

/// A pass's [`piece_layout`], kept from one particle step to the next on
/// the thread that leads it: the layout is a function of the pass's pair
/// list (the same from one build to the next), its grains, its
/// `whole_below`, the pool's threads and the levers, so it is cut again
/// only when one of them changed. Cutting it was about 1 700 of the
/// leader's instructions a pass (callgrind, agitated bed, two threads).
/// A new cut moves the ranges by what the passes of the last layout for
/// the same threads and levers found ([`Layout::next_moves`]), kept across
/// cuts for other threads or levers (the thread chooser's one-thread calls,
/// `bench dem --against-one`'s rounds).
#[derive(Default)]
pub struct LayoutCache {
    kept: Option<(LayoutKey, std::rc::Rc<Layout>)>,
    /// The moves for the next cut, by threads and levers switched off.
    moves: Vec<((usize, usize), Vec<i64>)>,
}

/// What a [`LayoutCache`]'s layout was cut for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct LayoutKey {
    /// The pair list's CSR table (its address) and its build count.
    table: usize,
    builds: u64,
    n: usize,
    whole_below: usize,
    threads: usize,
    levers_off: usize,
}

impl LayoutCache {
    /// The layout of a pass over the `n` grains of the list whose CSR table
    /// by grain is `table`, at its `builds`-th build: the kept one if it was
    /// cut for the same, else `cut(moves)`'s, kept, where `moves` are the
    /// [`Layout::next_moves`] of the last layout cut for the same threads
    /// and levers (none before one), for [`piece_layout`]. A layout kept
    /// for another list at the same address and build count is still a
    /// valid one for these `n` grains and `whole_below` (the pass's numbers
    /// do not depend on it), only not weighed for them.
    pub fn get(
        &mut self,
        table: &[u32],
        builds: u64,
        n: usize,
        whole_below: usize,
        cut: impl FnOnce(&[i64]) -> Layout,
    ) -> std::rc::Rc<Layout> {
        let key = LayoutKey {
            table: table.as_ptr() as usize,
            builds,
            n,
            whole_below,
            threads: rayon::current_num_threads(),
            levers_off: LEVERS_OFF.load(Ordering::Relaxed),
        };
        self.get_keyed(key, cut)
    }

    /// A cache that holds `layout` for these inputs, as [`LayoutCache::get`]
    /// takes them, so that a pass's own `get` runs on it: tests of a pass on
    /// a given layout.
    #[cfg(test)]
    pub(crate) fn holding(table: &[u32], builds: u64, n: usize, whole_below: usize, layout: Layout) -> LayoutCache {
        let mut kept = LayoutCache::default();
        kept.get(table, builds, n, whole_below, |_| layout);
        kept
    }

    /// [`LayoutCache::get`] for the inputs in `key`.
    fn get_keyed(&mut self, key: LayoutKey, cut: impl FnOnce(&[i64]) -> Layout) -> std::rc::Rc<Layout> {
        if let Some((k, layout)) = &self.kept {
            if *k == key {
                return layout.clone();
            }
            let (at, moves) = ((k.threads, k.levers_off), layout.next_moves());
            match self.moves.iter_mut().find(|m| m.0 == at) {
                Some(m) => m.1 = moves,
                None => self.moves.push((at, moves)),
            }
        }
        let at = (key.threads, key.levers_off);
        let moves = self.moves.iter().find(|m| m.0 == at).map_or(&[][..], |m| &m.1[..]);
        let layout = std::rc::Rc::new(cut(moves));
        self.kept = Some((key, layout.clone()));
        layout
    }
}

/// `v` cut at `bounds` (nondecreasing offsets into `v`, the first 0 and the
/// last `v.len()`): the slices between them, in order, without allocating.
/// Several arrays cut at the same pieces' bounds and zipped give a pass's pieces.
pub fn split_at_bounds<T>(v: &mut [T], bounds: impl IntoIterator<Item = usize>) -> impl Iterator<Item = &mut [T]> {
    let mut bounds = bounds.into_iter();
    let (mut rest, mut at) = (v, bounds.next().unwrap_or(0));
    debug_assert_eq!(at, 0, "bounds start at 0");
    std::iter::from_fn(move || {
        let b = bounds.next()?;
        let (piece, tail) = std::mem::take(&mut rest).split_at_mut(b - at);
        (rest, at) = (tail, b);
        Some(piece)
    })
}

/// The `threads + 1` ends of the threads' ranges of `count` pieces: range
/// `t` starts at the first piece with at least `t / threads` of the work
/// (`before`, as in [`owned_pieces_weighted`]) before it, so each range's
/// work is its share to within one piece's.
fn cuts_at_equal_work(count: usize, threads: usize, before: impl Fn(usize) -> u64) -> Vec<usize> {
    let total = before(count) as u128;
    let start = |t: usize| {
        let share = (t as u128 * total / threads as u128) as u64;
        let (mut lo, mut hi) = (0, count);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if before(mid) < share { lo = mid + 1 } else { hi = mid }
        }
        lo
    };
    (0..threads).map(start).chain(std::iter::once(count)).collect()
}

/// Parts of the hand-out, of the fused pass and of the pair kernel's
/// vectors that a benchmark switches off to measure, in the same run, what
/// each gives (`bench dem --against-one --without`). On by default; the
/// numbers are the same either way (results in piece order, the same
/// operations in every vector width).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lever {
    /// Phases handed to the spinning workers through the [`Team`], not rayon's queues.
    Team,
    /// Threads' ranges cut at equal work ([`owned_pieces_weighted`]), not equal piece counts.
    Weights,
    /// The next particle step's first half kick and drift in the fused
    /// forces-and-kick pass (`integrate::DriftAhead`), not in a pass of their own.
    DriftAhead,
    /// The pair kernel's and the fused forces pass's ranges cut at the same
    /// grain (both by pairs as first grain, at a chunk of
    /// `integrate::GRAIN_CHUNK`), so that the grains between two cuts do not
    /// cross between the cores twice a particle step; without it the forces
    /// pass cuts by pairs as second grain, and the pair kernel at its own
    /// pieces, up to 1300 grains apart on the agitated bed. (Each pass's
    /// [`Lever::Rebalance`] then moves its ranges by what its own passes
    /// found.)
    AlignCuts,
    /// The last pieces in each thread's range a quarter of the others'
    /// size, in the pair kernel and in the fused forces pass (there above
    /// the wall's grains, without fluid forces), so that a range ends at
    /// most a small piece after the other thread ran out of work, instead
    /// of a whole one (about 9 and 7 us on the peer's beds).
    EndPieces,
    /// The pair-list build's parallel parts handed to the [`Team`]
    /// ([`owned_pieces`], [`join`]); without it they go through rayon's
    /// queues ([`outside_team`]), as the build's parallel iterators did.
    BuildTeam,
    /// The threads' ranges of the pair kernel and the fused forces pass
    /// moved at each cut by the items the threads took from each other's
    /// ranges in the last layout's passes ([`Layout`]); without it they
    /// stay at equal pairs.
    Rebalance,
    /// The pair kernel's touch test and contact law in AVX-512's eight
    /// lanes where the CPU has it (`contact::law_in_lanes`); without it,
    /// AVX2's four and the touch test one pair at a time.
    Avx512,
    /// The SIMPLEC gas's loops compiled for AVX-512 or AVX2 where the CPU
    /// has them ([`crate::wide`]), and its rows' loops in their vectorised
    /// form (the inner columns apart from the periodic ends; the momentum
    /// equations' ordinary rows apart from the walls'); without it, the
    /// build's baseline and the general loops, as the tests compare.
    WideGas,
    /// The pair kernel's touch test and the fused forces pass's sums by
    /// second grain ask for the lines they will gather a few dozen pairs or
    /// grains ahead (`contact::PREFETCH_PAIRS`, `contact::PREFETCH_GRAINS`);
    /// without it they rely on the CPU's own prefetchers, which do not
    /// follow these indexed loads across a bed wider than the caches. Only
    /// on stores of `contact::PREFETCH_FROM_GRAINS` grains or more.
    Prefetch,
}

/// The levers switched off, one bit each.
static LEVERS_OFF: AtomicUsize = AtomicUsize::new(0);

impl Lever {
    fn bit(self) -> usize {
        1 << self as usize
    }

    /// Switches the lever on or off for every pool of the process.
    pub fn set(self, on: bool) {
        if on {
            LEVERS_OFF.fetch_and(!self.bit(), Ordering::Relaxed);
        } else {
            LEVERS_OFF.fetch_or(self.bit(), Ordering::Relaxed);
        }
    }

    /// Whether the lever is on.
    pub fn is_on(self) -> bool {
        LEVERS_OFF.load(Ordering::Relaxed) & self.bit() == 0
    }
}

/// Where the pool's time went in the phases handed to a [`Team`], summed
/// over a stretch of a run (`bench dem` prints it): what the other threads
/// did while they waited in the team, and what the leading thread waited
/// for at the end of each phase. Counted between [`HandOut::start`] and
/// [`HandOut::take`] (paused by [`HandOut::count`]); while not counting it costs one relaxed load per
/// phase and per job a spinner runs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HandOut {
    /// Phases handed to the team.
    pub phases: u64,
    /// The leader's time from opening a phase to every thread done with it [s].
    pub phase_s: f64,
    /// Of that, the leader's wait for the others once its own pieces were done [s].
    pub leader_wait_s: f64,
    /// The spinners' time in the team's loop, summed over spinners [s].
    pub spinner_s: f64,
    /// Of that, time running work: the team's phases and rayon jobs (a
    /// pair-list build's parallel parts) [s]. The rest is time they had
    /// nothing to do: the leader's serial code between phases.
    pub spinner_work_s: f64,
    /// Times a spinner left the team for rayon's sleep, finding no work for
    /// [`SPIN_IDLE_LIMIT_S`]: the rest of that call's phases go through
    /// rayon's queues to a worker that has to wake.
    pub spinner_leaves: u64,
    /// Times the leader asked the workers that left back ([`Team::recall`]).
    pub recalls: u64,
    /// Passes of pieces in the threads' ranges ([`owned_pieces_in_ranges`],
    /// on several threads) and their pieces.
    pub ranged_passes: u64,
    pub ranged_pieces: u64,
    /// Of those pieces, the ones a thread took from the end of another's
    /// range once its own was done: from a range below its own, and from
    /// one above. Many one way, pass after pass, say the ranges' weights
    /// misjudge the work; a few each way are what the end pieces are for.
    pub pieces_from_lower: u64,
    pub pieces_from_higher: u64,
}

/// The [`HandOut`] counters [ns], and whether they count.
static HAND_OUT_ON: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
static HAND_OUT_NS: [AtomicU64; 11] = [const { AtomicU64::new(0) }; 11];
const PHASES: usize = 0;
const PHASE_NS: usize = 1;
const LEADER_WAIT_NS: usize = 2;
const SPINNER_NS: usize = 3;
const SPINNER_WORK_NS: usize = 4;
const SPINNER_LEAVES: usize = 5;
const RECALLS: usize = 6;
const RANGED_PASSES: usize = 7;
const RANGED_PIECES: usize = 8;
const FROM_LOWER: usize = 9;
const FROM_HIGHER: usize = 10;

impl HandOut {
    /// Zeroes the counters and starts counting.
    pub fn start() {
        for c in &HAND_OUT_NS {
            c.store(0, Ordering::Relaxed);
        }
        HAND_OUT_ON.store(true, Ordering::SeqCst);
    }

    /// Stops counting and returns what was counted since [`HandOut::start`].
    /// A spinner still in the loop has its loop time counted up to when it
    /// leaves it, so take the figures after the parallel work returned.
    pub fn take() -> HandOut {
        HAND_OUT_ON.store(false, Ordering::SeqCst);
        let ns = |k: usize| HAND_OUT_NS[k].load(Ordering::SeqCst);
        let s = |k: usize| ns(k) as f64 * 1e-9;
        HandOut {
            phases: ns(PHASES),
            phase_s: s(PHASE_NS),
            leader_wait_s: s(LEADER_WAIT_NS),
            spinner_s: s(SPINNER_NS),
            spinner_work_s: s(SPINNER_WORK_NS),
            spinner_leaves: ns(SPINNER_LEAVES),
            recalls: ns(RECALLS),
            ranged_passes: ns(RANGED_PASSES),
            ranged_pieces: ns(RANGED_PIECES),
            pieces_from_lower: ns(FROM_LOWER),
            pieces_from_higher: ns(FROM_HIGHER),
        }
    }

    /// Stops (false) or goes on (true) counting, keeping the counts: for
    /// figures of some calls of a run only (`bench dem --against-one`'s
    /// calls on all threads).
    pub fn count(on: bool) {
        HAND_OUT_ON.store(on, Ordering::SeqCst);
    }

    fn counting() -> bool {
        HAND_OUT_ON.load(Ordering::Relaxed)
    }

    fn add(k: usize, since: std::time::Instant) {
        HAND_OUT_NS[k].fetch_add(since.elapsed().as_nanos() as u64, Ordering::Relaxed);
    }
}

/// The untaken pieces `[front, back)` of one thread's range, both in one
/// atomic word (front in the low 32 bits) so that a take from either end
/// sees the other's.
struct Range(AtomicU64);

impl Range {
    fn new(front: usize, back: usize) -> Range {
        Range(AtomicU64::new(front as u64 | (back as u64) << 32))
    }

    fn take(&self, from_back: bool) -> Option<usize> {
        let mut v = self.0.load(Ordering::Acquire);
        loop {
            let (front, back) = (v & 0xffff_ffff, v >> 32);
            if front >= back {
                return None;
            }
            let (taken, next) =
                if from_back { (back - 1, front | (back - 1) << 32) } else { (front, (front + 1) | back << 32) };
            match self.0.compare_exchange_weak(v, next, Ordering::AcqRel, Ordering::Acquire) {
                Ok(_) => return Some(taken as usize),
                Err(now) => v = now,
            }
        }
    }

    fn take_front(&self) -> Option<usize> {
        self.take(false)
    }

    fn take_back(&self) -> Option<usize> {
        self.take(true)
    }
}

/// The other workers of a pool, spinning while one worker runs the steps,
/// and the one job they are offered at a time: a fork-join without rayon's
/// job queues. Handing a phase to a spinning worker through rayon (a job on
/// the entering worker's deque, stolen; a latch at the end) took about 1 us
/// to start and 1 us to join on this VM, against 20-40 us of work a phase
/// on the peer's beds on two threads; here the spinner sees the job in one
/// cache-line transfer.
///
/// The entering worker leads ([`Team::lead`]); the spinners call
/// [`Team::serve`] in their loop and [`Team::leave`] when they stop.
/// [`owned_pieces`] offers its work to the calling thread's team when every
/// other worker of the pool is in it, and falls back to rayon otherwise.
pub struct Team {
    /// Generation of the job, times two, plus one while it is open.
    state: AtomicU64,
    /// Spinners inside [`Team::serve`]'s look at the job; the leader closes
    /// the job and then waits for none, so no spinner sees a job that is gone.
    active: AtomicUsize,
    /// Spinners in the loop (they join with [`Team::join`], leave with [`Team::leave`]).
    members: AtomicUsize,
    /// The open job; written only by the leader while no job is open.
    job: UnsafeCell<Option<&'static (dyn Fn() + Sync)>>,
    /// A panic of a job run by a spinner, passed on to the leader.
    panic: Mutex<Option<Box<dyn std::any::Any + Send>>>,
    /// Brings workers that left the loop back into it ([`Team::recall`]);
    /// set by [`with_workers_awake`] for the time the team leads, used by
    /// the leader only.
    recall: UnsafeCell<Option<&'static (dyn Fn() + Sync)>>,
    /// When the leader last broadcast the spinners' loop (the call's first
    /// broadcast, or a recall).
    recalled_at: Cell<Option<std::time::Instant>>,
}

// SAFETY: `job` is written by the leader only while the job is closed and no
// spinner is active, and read by spinners only while it is open (the state's
// release/acquire orders the write before the reads). `recall` and
// `recalled_at` are the leader's alone.
unsafe impl Sync for Team {}

/// The least time between two recalls of the workers that left a team [s]:
/// a worker that left stays out at least this long, so that on a machine
/// with more runnable threads than cores the spinners do not come straight
/// back for the core the leader needs (the thread chooser then moves the
/// calls to one thread).
const RECALL_GAP_S: f64 = 1e-3;

thread_local! {
    /// The team the current thread leads, if any.
    static LED: Cell<Option<*const Team>> = const { Cell::new(None) };
}

impl Default for Team {
    fn default() -> Team {
        Team {
            state: AtomicU64::new(0),
            active: AtomicUsize::new(0),
            members: AtomicUsize::new(0),
            job: UnsafeCell::new(None),
            panic: Mutex::new(None),
            recall: UnsafeCell::new(None),
            recalled_at: Cell::new(None),
        }
    }
}

impl Team {
    /// Runs `f` with this team as the current thread's (for [`owned_pieces`]).
    pub fn lead<R>(&self, f: impl FnOnce() -> R) -> R {
        struct Restore(Option<*const Team>);
        impl Drop for Restore {
            fn drop(&mut self) {
                LED.with(|l| l.set(self.0));
            }
        }
        let _restore = Restore(LED.with(|l| l.replace(Some(self as *const Team))));
        f()
    }

    /// A spinner enters the loop.
    pub fn join(&self) {
        self.members.fetch_add(1, Ordering::SeqCst);
    }

    /// A spinner leaves the loop: jobs are no longer offered to it.
    pub fn leave(&self) {
        self.members.fetch_sub(1, Ordering::SeqCst);
    }

    /// Spinners in the loop.
    pub fn members(&self) -> usize {
        self.members.load(Ordering::SeqCst)
    }

    /// For the leader, when a worker is missing from the loop: asks the
    /// workers that left it (finding no work for the idle limit, as when
    /// the leader lost its core for a while) back, at most once per
    /// [`RECALL_GAP_S`]. Before, a worker that left stayed out for the rest
    /// of the call: on this 2-vCPU VM the leader lost its core for over
    /// 200 us 14-68 times in a run of 200 calls, and every phase after that
    /// went through rayon's queues to a worker that had to wake.
    fn recall(&self) {
        let due = self.recalled_at.get().is_none_or(|t| t.elapsed().as_secs_f64() > RECALL_GAP_S);
        // SAFETY: read by the leader only, while `with_workers_awake` keeps the closure alive.
        if let (true, Some(recall)) = (due, unsafe { *self.recall.get() }) {
            // The first is the call's own broadcast, not a recall.
            if HandOut::counting() && self.recalled_at.get().is_some() {
                HAND_OUT_NS[RECALLS].fetch_add(1, Ordering::Relaxed);
            }
            self.recalled_at.set(Some(std::time::Instant::now()));
            recall();
        }
    }

    /// For a spinner: runs the open job if it is one this spinner has not
    /// run (`seen`, the last generation it ran); true if it ran one.
    pub fn serve(&self, seen: &mut u64) -> bool {
        let s = self.state.load(Ordering::Acquire);
        if s & 1 == 0 || s == *seen {
            return false;
        }
        // Active before the second look: the leader closes, then waits for
        // no active spinner, so a job seen open here stays alive until done.
        self.active.fetch_add(1, Ordering::SeqCst);
        let ran = self.state.load(Ordering::SeqCst) == s;
        if ran {
            *seen = s;
            // SAFETY: the job is open (just checked, after becoming active),
            // so the leader has written it and will not drop it before
            // `active` falls back.
            let job = unsafe { (*self.job.get()).expect("an open job is set") };
            let t0 = HandOut::counting().then(std::time::Instant::now);
            if let Err(p) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(job)) {
                self.panic.lock().unwrap().get_or_insert(p);
            }
            if let Some(t0) = t0 {
                HandOut::add(SPINNER_WORK_NS, t0);
            }
        }
        self.active.fetch_sub(1, Ordering::SeqCst);
        ran
    }

    /// Runs `work` on the calling thread and on the team's spinners, if the
    /// calling thread leads a team with `threads - 1` spinners; false (and
    /// nothing run) if not.
    fn run_on_current(threads: usize, work: &(dyn Fn() + Sync)) -> bool {
        if !Lever::Team.is_on() {
            return false;
        }
        let Some(team) = LED.with(|l| l.get()) else { return false };
        // SAFETY: `lead` keeps the team alive while it is the current thread's.
        let team = unsafe { &*team };
        // Every other worker in the loop, and no job open already (an
        // `owned_pieces` inside a piece: the cell is in use).
        if team.state.load(Ordering::Relaxed) & 1 == 1 {
            return false;
        }
        if team.members() + 1 < threads {
            team.recall();
            return false;
        }
        // SAFETY: the job is closed and no spinner is active (every job is
        // closed, and its spinners waited for, before `run_on_current`
        // returns), so no one reads the cell; the lifetime is only widened
        // for the time the job is open, which ends before `work` is dropped.
        unsafe {
            *team.job.get() = Some(std::mem::transmute::<&(dyn Fn() + Sync), &'static (dyn Fn() + Sync)>(work));
        }
        let open = team.state.load(Ordering::Relaxed) + 1;
        let t_open = HandOut::counting().then(std::time::Instant::now);
        team.state.store(open, Ordering::SeqCst);
        // Closed and waited for also when `work` panics here.
        struct Close<'a>(&'a Team, u64);
        impl Drop for Close<'_> {
            fn drop(&mut self) {
                self.0.state.store(self.1 + 1, Ordering::SeqCst);
                while self.0.active.load(Ordering::SeqCst) != 0 {
                    std::hint::spin_loop();
                }
                // SAFETY: closed, no spinner active.
                unsafe { *self.0.job.get() = None };
            }
        }
        // When the leader's own pieces are done (the close then waits for the others).
        let t_own;
        {
            let _close = Close(team, open);
            work();
            t_own = t_open.map(|_| std::time::Instant::now());
        }
        if let (Some(t_open), Some(t_own)) = (t_open, t_own) {
            HAND_OUT_NS[PHASES].fetch_add(1, Ordering::Relaxed);
            HandOut::add(PHASE_NS, t_open);
            HandOut::add(LEADER_WAIT_NS, t_own);
        }
        // Taken before the unwind: a lock held through it would be poisoned.
        let panic = team.panic.lock().unwrap().take();
        if let Some(p) = panic {
            std::panic::resume_unwind(p);
        }
        true
    }
}

/// How long a spinning worker waits without work before it goes back to
/// rayon's sleep, and how long the entering worker waits for the others to
/// start spinning [s]. The parallel phases of a step come every few tens
/// of microseconds; a gap much longer than that means the thread feeding
/// them lost its core (a machine with more runnable threads than cores),
/// and a spinner that kept going would take the core it needs.
pub const SPIN_IDLE_LIMIT_S: f64 = 200e-6;

/// Looks at the team's job ([`Team`]) between two looks at
/// rayon's queues, a pause instruction apart: the phases' jobs come through
/// the team, so it is watched most closely.
const TEAM_POLLS: usize = 100;

/// Runs `f` on this worker while the pool's other workers wait for work
/// spinning, instead of going to sleep between the parallel phases. A step
/// of 8000 grains is a few hundred microseconds in five or six parallel
/// phases; a worker that fell asleep between them took tens of microseconds
/// to wake, about as long as its share of a phase, and the second thread
/// gave 1.27x on the agitated bed. The spinning is bounded: a worker that
/// finds no work for [`SPIN_IDLE_LIMIT_S`] goes back to rayon's own sleep
/// (which wakes it for the next job, only later), the next phase asks it
/// back into the loop ([`Team::recall`], at most once a millisecond), and
/// the entering worker waits no longer than the limit for the others to
/// start. On a quiet machine the gaps between phases are far shorter and
/// the workers spin throughout;
/// on a machine with more runnable threads than cores they soon sleep, and
/// more threads than free cores no longer collapse the run
/// (`bench/shared_machine.sh`). While they spin, the workers form the
/// entering worker's [`Team`]: [`owned_pieces`] hands them its phases
/// directly, not through rayon's queues (what that saves:
/// `bench dem --against-one --without team`).
pub fn with_workers_awake<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    with_workers_awake_for(std::time::Duration::from_secs_f64(SPIN_IDLE_LIMIT_S), f)
}

/// [`with_workers_awake`] with the spinners' idle limit, and the entering
/// worker's wait for them, set to `idle_limit` (a test sets it long, so
/// that the spinners stay in the team however loaded the machine).
fn with_workers_awake_for<R: Send>(idle_limit: std::time::Duration, f: impl FnOnce() -> R + Send) -> R {
    use std::sync::atomic::AtomicBool;
    use std::time::Instant;
    let others = rayon::current_num_threads().saturating_sub(1);
    let Some(me) = rayon::current_thread_index().filter(|_| others > 0) else {
        return f();
    };
    let stop = AtomicBool::new(false);
    let team = Team::default();
    thread_local! {
        /// Whether this worker is in a spinner loop already (a recall's
        /// broadcast reaches the workers still in it too, through
        /// `rayon::yield_now`; so does another team's).
        static SPINNING: Cell<bool> = const { Cell::new(false) };
    }
    rayon::scope(|s| {
        // A broadcast, not one spawned job per other worker: rayon wakes every
        // worker for a broadcast, while a job pushed on this worker's own
        // queue may wake no one ("the existing thread should eventually pop
        // the job", rayon-core's `new_internal_jobs`), and this worker never
        // pops it: a bench run hung so, its other worker asleep. Each worker
        // runs only its own copy of a broadcast, so none can end up spinning
        // on this worker (this worker's copy returns at once).
        let spinner = |_: &rayon::Scope<'_>, ctx: rayon::BroadcastContext<'_>| {
            // Not on a worker that leads a team of its own (a pool shared by
            // two callers of `with_workers_awake`): it would spin here, inside
            // its own phases, for as long as this team gives work.
            let leads = LED.with(|l| l.get().is_some());
            if ctx.index() == me || leads || stop.load(Ordering::Acquire) || SPINNING.with(|x| x.replace(true)) {
                return;
            }
            struct Spinning;
            impl Drop for Spinning {
                fn drop(&mut self) {
                    SPINNING.with(|x| x.set(false));
                }
            }
            let _spinning = Spinning;
            team.join();
            struct Leave<'a>(&'a Team);
            impl Drop for Leave<'_> {
                fn drop(&mut self) {
                    self.0.leave();
                }
            }
            let _leave = Leave(&team);
            let (mut last_work, mut seen) = (Instant::now(), 0);
            // Counted from here to the loop's end, when counting.
            struct InLoop(Option<Instant>);
            impl Drop for InLoop {
                fn drop(&mut self) {
                    if let Some(t) = self.0 {
                        HandOut::add(SPINNER_NS, t);
                    }
                }
            }
            let _in_loop = InLoop(HandOut::counting().then_some(last_work));
            'spin: while !stop.load(Ordering::Acquire) {
                // The team's job, looked for in a tight loop for a while: it
                // is what the phases of the steps hand out.
                for _ in 0..TEAM_POLLS {
                    if team.serve(&mut seen) {
                        last_work = Instant::now();
                        continue 'spin;
                    }
                    std::hint::spin_loop();
                }
                // Then one pending rayon job of the pool, if there is one;
                // if not, hands the core to any other runnable thread (a no-op
                // on an idle core), and after a long gap without work stops.
                let t0 = _in_loop.0.map(|_| Instant::now());
                if rayon::yield_now() == Some(rayon::Yield::Executed) {
                    if let Some(t0) = t0 {
                        HandOut::add(SPINNER_WORK_NS, t0);
                    }
                    last_work = Instant::now();
                } else if last_work.elapsed() > idle_limit {
                    if HandOut::counting() {
                        HAND_OUT_NS[SPINNER_LEAVES].fetch_add(1, Ordering::Relaxed);
                    }
                    return;
                } else {
                    std::thread::yield_now();
                }
            }
        };
        let recall = || s.spawn_broadcast(spinner);
        // SAFETY: the leader calls it only below (the first broadcast, and
        // inside `team.lead`), and the cell is emptied before `recall` goes
        // out of scope.
        unsafe {
            *team.recall.get() = Some(std::mem::transmute::<&(dyn Fn() + Sync), &'static (dyn Fn() + Sync)>(&recall));
        }
        struct Forget<'a>(&'a Team);
        impl Drop for Forget<'_> {
            fn drop(&mut self) {
                // SAFETY: the leader's own cell, emptied once it no longer leads.
                unsafe { *self.0.recall.get() = None };
            }
        }
        let _forget = Forget(&team);
        // The first broadcast through the recall, so that the first phases do
        // not broadcast again while its copies are on their way to workers
        // that are still waking.
        team.recall();
        // Until every other worker spins, or the wait says they cannot get
        // a core: the parallel phases of `f` then start with them awake.
        let t0 = Instant::now();
        while team.members() < others && t0.elapsed() < idle_limit {
            std::hint::spin_loop();
        }
        // Stopped on the way out, also when `f` panics: the scope waits for
        // its spinners before it passes the panic on, and would wait forever.
        struct StopOnDrop<'a>(&'a AtomicBool);
        impl Drop for StopOnDrop<'_> {
            fn drop(&mut self) {
                self.0.store(true, Ordering::Release);
            }
        }
        let _stop = StopOnDrop(&stop);
        team.lead(f)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    /// With the workers spinning, parallel work still runs, and a panic in
    /// the steps reaches the caller instead of leaving the scope waiting on
    /// its spinners (run on a thread of its own, so that a hang fails).
    #[test]
    fn spinning_workers_run_the_work_and_let_a_panic_through() {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
            let sum: u64 = pool.install(|| with_workers_awake(|| (0..100_000u64).into_par_iter().sum()));
            let panicked = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                pool.install(|| with_workers_awake(|| -> u64 { panic!("a system failed") }))
            }))
            .is_err();
            tx.send((sum, panicked)).unwrap();
        });
        let (sum, panicked) = rx.recv_timeout(std::time::Duration::from_secs(60)).expect("no hang");
        assert_eq!(sum, 99_999 * 100_000 / 2);
        assert!(panicked);
    }

    /// Entering the pool again and again, as `advance` does every few steps:
    /// the other workers come to spin every time (the spinners were once jobs
    /// on the entering worker's own queue, which rayon need not wake anyone
    /// for; a bench run hung with its other worker asleep), and leave when
    /// work stops coming. Two and three threads, thousands of entries, some
    /// after a pause long enough for idle workers to fall asleep, some whose
    /// work pauses longer than the spinners' idle limit. Run on a thread of
    /// its own: the test fails on a hang, which it tells from a slow machine
    /// by progress (no entry completed for 60 s), not by a total time.
    #[test]
    fn spinning_workers_start_on_every_entry() {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for threads in [2, 3] {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                for k in 0..4_000u64 {
                    let sum: u64 = pool.install(|| {
                        with_workers_awake(|| {
                            let a: u64 = (0..1000u64).into_par_iter().sum();
                            if k % 500 == 7 {
                                // A serial stretch past the idle limit: the spinners sleep, then the next phase wakes them.
                                std::thread::sleep(std::time::Duration::from_secs_f64(5.0 * SPIN_IDLE_LIMIT_S));
                            }
                            a + (0..1000u64).into_par_iter().sum::<u64>()
                        })
                    });
                    assert_eq!(sum, 999 * 1000);
                    if k % 1000 == 0 {
                        std::thread::sleep(std::time::Duration::from_millis(5));
                    }
                    tx.send(()).unwrap();
                }
            }
        });
        let mut entries = 0u64;
        while entries < 8_000 {
            rx.recv_timeout(std::time::Duration::from_secs(60)).expect("no entry for 60 s: a hang");
            entries += 1;
        }
    }

    /// A worker that left the team (no work for the idle limit, as when the
    /// leader lost its core) is asked back by the next phase, and the phases
    /// after it reach it through the team again; before, it stayed out for
    /// the rest of the call. Fails on no progress for 60 s, not on a total
    /// time.
    #[test]
    fn a_worker_that_left_the_team_is_asked_back() {
        use std::time::{Duration, Instant};
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
            pool.install(|| {
                with_workers_awake_for(Duration::from_millis(20), || {
                    // SAFETY: `with_workers_awake_for` leads its team while this runs.
                    let team = unsafe { &*LED.with(|l| l.get()).expect("the caller leads a team") };
                    let within = |what: &str, done: &dyn Fn() -> bool| {
                        let t0 = Instant::now();
                        while !done() {
                            assert!(t0.elapsed() < Duration::from_secs(60), "{what} within 60 s");
                            std::thread::sleep(Duration::from_micros(200));
                        }
                    };
                    // No phase for longer than the idle limit: the worker leaves.
                    within("the worker leaves", &|| team.members() == 0);
                    // Phases, each asking it back (at most once a millisecond),
                    // until one goes through the team (its generation moves).
                    within("a phase through the team again", &|| {
                        let before = team.state.load(Ordering::SeqCst);
                        let ran = owned_pieces(vec![(); 8], |c, ()| c);
                        assert_eq!(ran, (0..8).collect::<Vec<_>>());
                        team.state.load(Ordering::SeqCst) != before
                    });
                })
            });
            tx.send(()).unwrap();
        });
        rx.recv_timeout(Duration::from_secs(150)).expect("no hang");
    }

    /// The hand-out figures of a team's phases: every phase the team ran is
    /// counted (other tests' teams may add theirs: at least), the leader's
    /// wait is part of its phases' time, and the spinner's work part of its
    /// time in the loop.
    #[test]
    fn the_hand_out_counts_the_teams_phases() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        HandOut::start();
        let (ran, phases) = pool.install(|| {
            with_workers_awake_for(std::time::Duration::from_secs(60), || {
                // SAFETY: `with_workers_awake_for` leads its team while this runs.
                let team = unsafe { &*LED.with(|l| l.get()).expect("the caller leads a team") };
                let g0 = team.state.load(Ordering::SeqCst);
                let ran: usize = (0..200)
                    .map(|_| {
                        owned_pieces((0..16u64).collect(), |_, p| {
                            (0..20_000u64).fold(p, |a, b| a ^ b.wrapping_mul(a | 1))
                        })
                    })
                    .map(|r| r.len())
                    .sum();
                (ran, (team.state.load(Ordering::SeqCst) - g0) / 2)
            })
        });
        let h = HandOut::take();
        assert_eq!(ran, 200 * 16);
        assert!(phases > 0, "no phase went through the team");
        assert!(h.phases >= phases, "{h:?}: the team ran {phases}");
        assert!(h.phase_s > 0.0 && h.leader_wait_s <= h.phase_s, "{h:?}");
        assert!(h.spinner_work_s > 0.0 && h.spinner_work_s <= h.spinner_s, "{h:?}");
    }

    /// Every piece runs once, with its own index, and the results come back
    /// in piece order, on one thread and on several (with more threads than
    /// pieces, and a count that does not split evenly).
    #[test]
    fn every_piece_runs_once_and_results_keep_their_order() {
        for threads in [1, 2, 3, 8] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            for count in [0, 1, 2, 5, 17, 64] {
                let runs: Vec<std::sync::atomic::AtomicUsize> =
                    (0..count).map(|_| std::sync::atomic::AtomicUsize::new(0)).collect();
                let pieces: Vec<usize> = (0..count).map(|c| 1000 + c).collect();
                let out = pool.install(|| {
                    owned_pieces(pieces, |c, p| {
                        runs[c].fetch_add(1, Ordering::Relaxed);
                        (c, p)
                    })
                });
                assert_eq!(
                    out,
                    (0..count).map(|c| (c, 1000 + c)).collect::<Vec<_>>(),
                    "{threads} threads, {count} pieces"
                );
                assert!(runs.iter().all(|r| r.load(Ordering::Relaxed) == 1), "{threads} threads, {count} pieces");
            }
        }
    }

    /// The pieces are moved out of their vector and the results written in
    /// place by index, without a lock: each piece and each result is
    /// dropped exactly once (a piece by the call that took it, a result by
    /// its owner), on one thread and on several; after a panic in a piece
    /// nothing is dropped twice (a piece not yet taken may leak).
    #[test]
    fn every_piece_and_result_is_dropped_once() {
        /// Counts its drops in `drops[c]`.
        struct Token<'a>(usize, &'a [AtomicUsize]);
        impl Drop for Token<'_> {
            fn drop(&mut self) {
                self.1[self.0].fetch_add(1, Ordering::Relaxed);
            }
        }
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let count = 23;
            let piece_drops: Vec<AtomicUsize> = (0..count).map(|_| AtomicUsize::new(0)).collect();
            let result_drops: Vec<AtomicUsize> = (0..count).map(|_| AtomicUsize::new(0)).collect();
            let pieces: Vec<Token> = (0..count).map(|c| Token(c, &piece_drops)).collect();
            let cuts: Vec<usize> = (0..=threads).map(|t| t * count / threads).collect();
            let out = pool.install(|| {
                owned_pieces_in_ranges(pieces, &cuts, |c, p: Token| {
                    assert_eq!(p.0, c, "piece {c} is the c-th");
                    Token(c, &result_drops)
                })
            });
            assert!(out.iter().enumerate().all(|(c, r)| r.0 == c), "results in order");
            assert!(piece_drops.iter().all(|d| d.load(Ordering::Relaxed) == 1), "{threads} threads: pieces once");
            assert!(result_drops.iter().all(|d| d.load(Ordering::Relaxed) == 0), "results still held");
            drop(out);
            assert!(result_drops.iter().all(|d| d.load(Ordering::Relaxed) == 1), "{threads} threads: results once");
            // A panic in one piece: it reaches the caller, and nothing is dropped twice.
            let (piece_drops, result_drops): (Vec<AtomicUsize>, Vec<AtomicUsize>) =
                (0..count).map(|_| (AtomicUsize::new(0), AtomicUsize::new(0))).unzip();
            let pieces: Vec<Token> = (0..count).map(|c| Token(c, &piece_drops)).collect();
            let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                pool.install(|| {
                    owned_pieces_in_ranges(pieces, &cuts, |c, _p: Token| {
                        assert!(c != 11, "piece 11 fails");
                        Token(c, &result_drops)
                    })
                })
            }));
            assert!(caught.is_err(), "the panic reaches the caller");
            assert!(piece_drops.iter().all(|d| d.load(Ordering::Relaxed) <= 1), "{threads} threads: no piece twice");
            assert_eq!(piece_drops[11].load(Ordering::Relaxed), 1, "the failing piece dropped in its unwind");
            assert!(result_drops.iter().all(|d| d.load(Ordering::Relaxed) <= 1), "{threads} threads: no result twice");
        }
    }

    /// A range hands out each index once, from either end, and nothing after
    /// the two ends meet.
    #[test]
    fn a_range_gives_each_index_once_from_either_end() {
        let r = Range::new(3, 7);
        assert_eq!(
            (r.take_front(), r.take_back(), r.take_back(), r.take_front()),
            (Some(3), Some(6), Some(5), Some(4))
        );
        assert_eq!((r.take_front(), r.take_back()), (None, None));
    }

    /// Ranges cut at equal work: every piece still runs once, in order of
    /// results, however skewed the weights (all the work in one piece, none
    /// in most, a piece of zero work at the cut).
    #[test]
    fn weighted_ranges_run_every_piece_once_in_order() {
        for threads in [1, 2, 3, 8] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            for count in [1usize, 2, 7, 33] {
                for skew in 0..3 {
                    let w: Vec<u64> = (0..count as u64)
                        .map(|c| match skew {
                            0 => 1,
                            1 => {
                                if c == 0 {
                                    1000
                                } else {
                                    0
                                }
                            }
                            _ => c * c,
                        })
                        .collect();
                    let before: Vec<u64> = std::iter::once(0).chain(w.iter().scan(0, |a, &x| Some(*a + x))).collect();
                    let runs: Vec<AtomicUsize> = (0..count).map(|_| AtomicUsize::new(0)).collect();
                    let out = pool.install(|| {
                        owned_pieces_weighted(
                            (0..count).collect(),
                            |c| before[c],
                            |c, p| {
                                runs[c].fetch_add(1, Ordering::Relaxed);
                                c * 10 + p
                            },
                        )
                    });
                    assert_eq!(out, (0..count).map(|c| c * 11).collect::<Vec<_>>(), "{threads} threads, {count}");
                    assert!(runs.iter().all(|r| r.load(Ordering::Relaxed) == 1));
                }
            }
        }
    }

    /// The ranges' ends split the work evenly: each range's work is its
    /// share to within the largest piece's, for work that grows along the
    /// pieces (where equal piece counts give the first thread a small part
    /// of it), that sits in one piece, or that is even.
    #[test]
    fn the_ranges_are_cut_at_equal_work() {
        for (count, threads) in [(33usize, 2usize), (33, 3), (64, 2), (7, 3), (5, 8)] {
            for weight in [|c: u64| c * c, |c: u64| if c == 3 { 1000 } else { 0 }, |_: u64| 5] {
                let before = |c: usize| (0..c as u64).map(weight).sum::<u64>();
                let cuts = cuts_at_equal_work(count, threads, before);
                assert_eq!(cuts.len(), threads + 1);
                assert!(cuts[0] == 0 && cuts[threads] == count && cuts.windows(2).all(|w| w[0] <= w[1]), "{cuts:?}");
                let (total, largest) = (before(count) as f64, (0..count as u64).map(weight).max().unwrap() as f64);
                for w in cuts.windows(2) {
                    let work = (before(w[1]) - before(w[0])) as f64;
                    assert!(
                        (work - total / threads as f64).abs() <= largest,
                        "{count} pieces on {threads} threads: range {w:?} has {work} of {total}"
                    );
                }
            }
        }
    }

    /// The pieces cut to the ranges: contiguous, over every item, each
    /// range starting where `owned_pieces_weighted` would start it and ending
    /// in pieces of at most `end_piece` items; uniform pieces on one thread
    /// or with too few pieces.
    #[test]
    fn piece_layout_covers_the_items_and_ends_each_range_small() {
        let weight = |c: usize| (c * c % 7) as u64 + 1;
        let before = |c: usize| (0..c).map(weight).sum::<u64>();
        for (n, threads) in [(8000usize, 2usize), (8000, 3), (1000, 2), (1100, 4)] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let layout = pool.install(|| piece_layout(n, 100, 25, 0, before, &[]));
            let (starts, ranges) = (&layout.starts, &layout.ranges);
            assert!(starts[0] == 0 && starts.windows(2).all(|w| w[0] < w[1]) && starts[starts.len() - 1] == n);
            let want: Vec<usize> =
                cuts_at_equal_work(n.div_ceil(100), threads, before).iter().map(|&c| (c * 100).min(n)).collect();
            assert_eq!(ranges.iter().map(|&r| starts[r]).collect::<Vec<_>>(), want, "{n} items, {threads} threads");
            for w in ranges.windows(2).filter(|w| w[1] > w[0]) {
                let last = starts[w[1]] - starts[w[1] - 1];
                assert!(last <= 25, "{n} items, {threads} threads: range {w:?} ends in {last} items");
            }
        }
        // Items below `whole_below` keep the uniform pieces, even where a range ends.
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let whole = |below: usize| pool.install(|| piece_layout(1000, 100, 25, below, |c| c as u64, &[]));
        let starts = whole(0).starts;
        assert!(starts.contains(&475), "{starts:?}");
        let Layout { starts, ranges, .. } = whole(450);
        let below: Vec<usize> = starts.iter().copied().filter(|&s| s <= 500).collect();
        assert_eq!(below, [0, 100, 200, 300, 400, 500], "{starts:?}");
        assert_eq!(ranges.iter().map(|&r| starts[r]).collect::<Vec<_>>(), [0, 500, 1000]);
        // Uniform pieces on one thread and with too few pieces.
        let uniform = |n: usize| (0..n).step_by(100).chain([n]).collect::<Vec<_>>();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        assert_eq!(one.install(|| piece_layout(8000, 100, 25, 0, before, &[])).starts, uniform(8000));
        assert_eq!(pool.install(|| piece_layout(300, 100, 25, 0, before, &[])).starts, uniform(300));
    }

    /// A layout's ranges move by what its passes took across them: half the
    /// items a pass took on average, on top of the moves it was cut with,
    /// in whole lines of 8 items, never below the whole pieces nor past the
    /// next range's start; and the items the threads of a real pass took
    /// from each other are counted once each way.
    #[test]
    fn a_layouts_ranges_move_by_what_its_passes_took() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let cut =
            |below: usize, moves: &[i64]| pool.install(|| piece_layout(1000, 100, 25, below, |c| c as u64, moves));
        let start = |l: &Layout| l.starts[l.ranges[1]];
        let layout = cut(0, &[]);
        assert_eq!((start(&layout), layout.next_moves()), (500, vec![0, 0]), "no pass: no move");
        // Range 0's thread fell behind: the other took 300 of its items in two passes.
        layout.excess[0].store(300, Ordering::Relaxed);
        layout.excess[1].store(-300, Ordering::Relaxed);
        layout.passes.store(2, Ordering::Relaxed);
        assert_eq!(layout.next_moves(), [0, -75]);
        let moved = cut(0, &layout.next_moves());
        assert_eq!((start(&moved), &moved.moved[..]), (424, &[0, -76][..]), "down to a line of 8 items");
        assert!(moved.starts.windows(2).all(|w| w[0] < w[1]) && moved.starts.last() == Some(&1000));
        for w in moved.ranges.windows(2) {
            assert!(moved.starts[w[1]] - moved.starts[w[1] - 1] <= 25, "ranges still end in small pieces");
        }
        // The moves add up from one cut to the next, and stop at the whole pieces and at the ends.
        moved.excess[0].store(100, Ordering::Relaxed);
        moved.passes.store(1, Ordering::Relaxed);
        assert_eq!(moved.next_moves(), [0, -126]);
        assert_eq!(start(&cut(450, &[0, -200])), 500, "not below the whole pieces");
        assert_eq!(start(&cut(0, &[0, 900])), 1000, "not past the last item");
        // A pass whose range 0 is slow on any thread: what was taken, and from where, adds up.
        let layout = cut(0, &[]);
        let out = pool.install(|| {
            layout.indices(|c| {
                if c < layout.ranges[1] {
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
                c
            })
        });
        assert_eq!(out, (0..layout.count()).collect::<Vec<_>>());
        let excess: Vec<i64> = layout.excess.iter().map(|e| e.load(Ordering::Relaxed)).collect();
        assert_eq!((excess.iter().sum::<i64>(), layout.passes.load(Ordering::Relaxed)), (0, 1), "{excess:?}");
        assert!(excess[0].unsigned_abs() <= 500 && excess[0] % 25 == 0, "{excess:?}: whole pieces of one range");
        // On one thread: a plain loop, nothing taken, no pass counted.
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let plain = one.install(|| piece_layout(1000, 100, 25, 0, |c| c as u64, &[]));
        one.install(|| plain.indices(|c| c));
        assert_eq!(plain.passes.load(Ordering::Relaxed), 0);
    }

    /// `indices_in_ranges` runs every index once and gives the results in
    /// index order, handed out (23 indices) and as a plain loop (3 indices,
    /// fewer than two a thread), on one, two and three threads; each piece
    /// of a `SharedSlice` cut by its index writes only its own items.
    #[test]
    fn indices_in_ranges_runs_each_index_once_in_order() {
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            for count in [23, 3] {
                let runs: Vec<AtomicUsize> = (0..count).map(|_| AtomicUsize::new(0)).collect();
                let mut items = vec![0usize; 4 * count];
                let cuts: Vec<usize> = (0..=threads).map(|t| t * count / threads).collect();
                let out = pool.install(|| {
                    let shared = SharedSlice::new(&mut items);
                    indices_in_ranges(count, &cuts, |c| {
                        runs[c].fetch_add(1, Ordering::Relaxed);
                        // SAFETY: index c's four items are its own, and c runs once.
                        unsafe { shared.range(4 * c, 4 * c + 4) }.fill(c + 1);
                        10 * c
                    })
                });
                assert_eq!(out, (0..count).map(|c| 10 * c).collect::<Vec<_>>(), "{threads} threads, {count}");
                assert!(runs.iter().all(|r| r.load(Ordering::Relaxed) == 1), "{threads} threads, {count}: once each");
                assert!(items.iter().enumerate().all(|(k, &x)| x == k / 4 + 1), "{threads} threads, {count}: items");
            }
        }
        let mut v = [0u8; 4];
        let shared = SharedSlice::new(&mut v);
        // SAFETY: one range, past the end: it must panic before any access.
        let past = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| unsafe { shared.range(2, 5) }.len()));
        assert!(past.is_err(), "a range past the array's end is refused");
    }

    /// A `LayoutCache` cuts once for the same list, build, grains and
    /// `whole_below`, and again when any of them changes. (The threads and
    /// the levers are in its key too; a cache is not `Send`, and the levers
    /// are the process's, so the test leaves those two alone.)
    #[test]
    fn layout_cache_cuts_again_only_when_its_inputs_change() {
        let (table, other) = (vec![0u32; 9], vec![0u32; 9]);
        let cuts = std::cell::Cell::new(0);
        let cut = |_: &[i64]| {
            cuts.set(cuts.get() + 1);
            Layout::new(vec![0, 8], vec![0, 1], vec![0])
        };
        let mut kept = LayoutCache::default();
        let first = kept.get(&table, 3, 8, 0, cut);
        let again = kept.get(&table, 3, 8, 0, cut);
        assert!(std::rc::Rc::ptr_eq(&first, &again) && cuts.get() == 1, "the same inputs: the kept layout");
        for (t, builds, n, whole_below) in [(&other, 3, 8, 0), (&table, 4, 8, 0), (&table, 4, 7, 0), (&table, 4, 7, 5)]
        {
            let before = cuts.get();
            kept.get(t, builds, n, whole_below, cut);
            assert_eq!(cuts.get(), before + 1, "changed inputs ({builds}, {n}, {whole_below}): cut again");
        }
        // The moves for two threads outlast a cut for one thread, and for other levers.
        let key = |threads: usize, builds: u64, levers_off: usize| LayoutKey {
            table: table.as_ptr() as usize,
            builds,
            n: 8,
            whole_below: 0,
            threads,
            levers_off,
        };
        let seen = std::cell::RefCell::new(Vec::new());
        let mut kept = LayoutCache::default();
        let mut cut_for = |k: LayoutKey, moved: Vec<i64>| {
            kept.get_keyed(k, |moves| {
                seen.borrow_mut().push(moves.to_vec());
                Layout::new(vec![0, 4, 8], vec![0, 1, 2][..k.threads + 1].to_vec(), moved)
            });
        };
        cut_for(key(2, 1, 0), vec![0, -40]);
        cut_for(key(1, 1, 0), vec![0]);
        cut_for(key(2, 1, 1 << 3), vec![0, 16]);
        cut_for(key(2, 2, 0), vec![0, -40]);
        cut_for(key(2, 2, 1 << 3), vec![0, 16]);
        let none: Vec<i64> = Vec::new();
        assert_eq!(*seen.borrow(), [none.clone(), none.clone(), none, vec![0, -40], vec![0, 16]]);
    }

    /// Slices cut at their bounds: each piece between two bounds, empty ones too.
    #[test]
    fn split_at_bounds_gives_the_slices_between_the_bounds() {
        let mut v: Vec<u32> = (0..10).collect();
        let pieces: Vec<Vec<u32>> = split_at_bounds(&mut v, [0, 3, 3, 7, 10]).map(|p| p.to_vec()).collect();
        assert_eq!(pieces, [vec![0, 1, 2], vec![], vec![3, 4, 5, 6], vec![7, 8, 9]]);
        for p in split_at_bounds(&mut v, [0, 5, 10]) {
            p[0] = 99;
        }
        assert_eq!((v[0], v[5], v[1]), (99, 99, 1));
    }

    /// Phases handed out through the team (`with_workers_awake`, as the
    /// simulation steps; here with an idle limit long enough that the
    /// spinners stay in the team on a loaded machine): thousands of calls,
    /// each piece once and the results in order, and pieces run on the other
    /// workers; a job inside a piece (which the team cannot take, its one
    /// job being open) falls back to rayon; a panic in a piece reaches the
    /// caller, also one on another worker, and the team works after it.
    /// Then, with the usual idle limit, calls after the spinners left (a
    /// pause past it) fall back to rayon. Two and three threads. The runs
    /// on other workers are waited for up to 60 s, not counted on.
    #[test]
    fn a_team_runs_every_piece_once_and_passes_panics_on() {
        let slow_piece = || {
            let t = std::time::Instant::now();
            while t.elapsed().as_secs_f64() < 2e-6 {
                std::hint::spin_loop();
            }
        };
        let check = |k: usize, me: usize, elsewhere: &AtomicUsize| {
            let count = 1 + k % 40;
            let runs: Vec<AtomicUsize> = (0..count).map(|_| AtomicUsize::new(0)).collect();
            let out = owned_pieces((0..count).collect(), |c, p: usize| {
                runs[c].fetch_add(1, Ordering::Relaxed);
                slow_piece();
                if rayon::current_thread_index() != Some(me) {
                    elsewhere.fetch_add(1, Ordering::Relaxed);
                }
                // Enough pieces to be handed out (not a plain loop).
                let inner: usize =
                    if c == 1 { owned_pieces((1..=8).collect(), |_, x: usize| x).iter().sum() } else { 0 };
                c + p + inner
            });
            let want: Vec<usize> = (0..count).map(|c| 2 * c + if c == 1 { 36 } else { 0 }).collect();
            assert_eq!(out, want, "call {k}");
            assert!(runs.iter().all(|r| r.load(Ordering::Relaxed) == 1), "call {k}");
        };
        let patience = std::time::Duration::from_secs(60);
        for threads in [2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let me = rayon::current_thread_index().unwrap();
                with_workers_awake_for(std::time::Duration::from_secs(3600), || {
                    // SAFETY: `with_workers_awake_for` leads this team for as long as this closure runs.
                    let team = unsafe { &*LED.with(|l| l.get()).expect("the caller leads a team") };
                    assert_eq!(team.members() + 1, threads, "every spinner joined (the wait is the idle limit)");
                    let (elsewhere, t0) = (AtomicUsize::new(0), std::time::Instant::now());
                    let mut k = 0;
                    while k < 3000 || (elsewhere.load(Ordering::Relaxed) == 0 && t0.elapsed() < patience) {
                        check(k, me, &elsewhere);
                        k += 1;
                    }
                    assert!(elsewhere.load(Ordering::Relaxed) > 0, "no piece ran on another worker in {k} calls");
                    let (panicked_elsewhere, t0) = (AtomicUsize::new(0), std::time::Instant::now());
                    let mut k = 0;
                    while k < 30 || (panicked_elsewhere.load(Ordering::Relaxed) == 0 && t0.elapsed() < patience) {
                        let bad = [0, 5, 9][k % 3];
                        let caught = std::panic::catch_unwind(|| {
                            owned_pieces((0..10).collect(), |c, _: usize| {
                                slow_piece();
                                if c == bad && rayon::current_thread_index() != Some(me) {
                                    panicked_elsewhere.fetch_add(1, Ordering::Relaxed);
                                }
                                assert!(c != bad, "piece {c} fails")
                            })
                        });
                        assert!(caught.is_err(), "the panic of piece {bad} reaches the caller");
                        assert_eq!(owned_pieces((0..10).collect(), |c, p: usize| c * p).len(), 10);
                        k += 1;
                    }
                    assert!(panicked_elsewhere.load(Ordering::Relaxed) > 0, "no panic on another worker");
                    assert_eq!(team.members() + 1, threads, "the spinners stayed");
                });
                with_workers_awake(|| {
                    std::thread::sleep(std::time::Duration::from_secs_f64(5.0 * SPIN_IDLE_LIMIT_S));
                    let elsewhere = AtomicUsize::new(0);
                    for k in 0..50 {
                        check(k, me, &elsewhere);
                    }
                });
            });
        }
    }

    /// `join` runs its two closures at the same time on two of the team's
    /// threads (the first waits until the second has started, which a
    /// serial run could never see), gives both results back, passes a panic
    /// of either on, and outside a team or on one thread is `rayon::join`.
    #[test]
    fn join_runs_both_sides_at_once_on_the_team() {
        let patience = std::time::Duration::from_secs(30);
        use std::sync::atomic::AtomicBool;
        let meet = |started: &AtomicBool| {
            let t0 = std::time::Instant::now();
            while !started.load(Ordering::Acquire) && t0.elapsed() < patience {
                std::hint::spin_loop();
            }
            started.load(Ordering::Acquire)
        };
        for threads in [2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let me = rayon::current_thread_index().unwrap();
                with_workers_awake_for(std::time::Duration::from_secs(3600), || {
                    for k in 0..200 {
                        let started = AtomicBool::new(false);
                        let ((met, on_a), (x, on_b)) = join(
                            || (meet(&started), rayon::current_thread_index()),
                            || {
                                started.store(true, Ordering::Release);
                                (k * 2, rayon::current_thread_index())
                            },
                        );
                        assert!(met, "call {k}: the second side had not started while the first ran");
                        assert_eq!(x, 2 * k);
                        // Either side may be the caller's: whoever comes first takes the first.
                        assert!(on_a != on_b && (on_a == Some(me) || on_b == Some(me)), "call {k}: {on_a:?} {on_b:?}");
                    }
                    for bad in [0, 1] {
                        let caught = std::panic::catch_unwind(|| {
                            join(
                                || assert!(bad != 0, "the first side fails"),
                                || assert!(bad != 1, "the second side fails"),
                            )
                        });
                        assert!(caught.is_err(), "the panic of side {bad} reaches the caller");
                    }
                    assert_eq!(join(|| 1, || 2), (1, 2), "the team still works after the panics");
                });
                // No team: rayon's join.
                assert_eq!(join(|| "a", || "b"), ("a", "b"));
            });
        }
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        assert_eq!(one.install(|| join(|| 3, || 4)), (3, 4));
    }
}
