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

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Runs `f(c, piece)` for every piece `c` on the current rayon pool, each
/// thread first on its own range of pieces (above), and returns the results
/// in piece order. On one thread (or for one piece) it is a plain loop.
pub fn owned_pieces<T: Send, R: Send>(pieces: Vec<T>, f: impl Fn(usize, T) -> R + Sync) -> Vec<R> {
    let count = pieces.len();
    let threads = rayon::current_num_threads().min(count);
    if threads <= 1 {
        return pieces.into_iter().enumerate().map(|(c, p)| f(c, p)).collect();
    }
    // A piece is taken once (the ranges' cursors say who), so its lock is
    // never contended: it only lets a thread move the piece out safely.
    let slots: Vec<Mutex<Option<T>>> = pieces.into_iter().map(|p| Mutex::new(Some(p))).collect();
    let results: Vec<Mutex<Option<R>>> = (0..count).map(|_| Mutex::new(None)).collect();
    let ranges: Vec<Range> = (0..threads).map(|t| Range::new(t * count / threads, (t + 1) * count / threads)).collect();
    let run = |c: usize| {
        let piece = slots[c].lock().unwrap().take().expect("each piece is taken once");
        let r = f(c, piece);
        *results[c].lock().unwrap() = Some(r);
    };
    let work = || {
        let me = rayon::current_thread_index().unwrap_or(0) % threads;
        while let Some(c) = ranges[me].take_front() {
            run(c);
        }
        for k in 1..threads {
            let other = &ranges[(me + k) % threads];
            while let Some(c) = other.take_back() {
                run(c);
            }
        }
    };
    // One job per other thread; the calling thread works too, and a job
    // that no other thread picked up finds nothing left when the scope runs
    // it here.
    rayon::scope(|s| {
        for _ in 1..threads {
            s.spawn(|_| work());
        }
        work();
    });
    results.into_iter().map(|r| r.into_inner().unwrap().expect("every piece ran")).collect()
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
