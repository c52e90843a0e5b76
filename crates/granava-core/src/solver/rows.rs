//! Row-parallel passes over grid-sized arrays: a `Team` runs a closure per row, split between
//! its threads, and `Sp` lets those tasks write their own rows of arrays they share.
//!
//! A run's team is made once and lives as long as the run: its helper threads wait between
//! passes (spinning briefly, then parked), so each pass costs one publication and one join of
//! a few hundred nanoseconds instead of a fork-join of the thread pool (tens of microseconds
//! when its workers have gone to sleep). That is what lets the small passes of a narrow
//! avalanche (a few thousand cells, some tens of microseconds each) use both cores.
//!
//! # Safety contract
//! The `unsafe` operations are `Sp::slice` and the team's hand-over of a pass's closure to
//! its helpers. They are sound because every use keeps these rules:
//! 1. an `Sp` is made by `Sp::new` from a `&mut` borrow of the whole array, inside one pass, and
//!    dropped at the end of that pass; nothing else reads or writes the array meanwhile;
//! 2. the task for row j slices only what belongs to row j (its cells `j·nx..(j+1)·nx`, its face
//!    row, or element j of a per-row array), and `Team::rows` hands each j to exactly one task;
//! 3. `Team::rows` returns only after every helper has finished the pass (and has stopped
//!    reading the closure), so the closure and what it borrows outlive their use.
//!
//! so no two live slices overlap. Each use site states only which rows are its own, with a
//! `// SAFETY:` line pointing here.

use std::cell::UnsafeCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering::*};
use std::thread::JoinHandle;
use std::time::Duration;

/// Below this many active cells a pass runs on the calling thread alone: handing rows to a
/// helper costs about a microsecond, a row of ~50 cells about five.
pub const PAR_MIN_CELLS: usize = 1000;
/// At most this many threads work on one run's rows (the calling thread included).
pub const MAX_THREADS: usize = 16;
/// Blocks of rows per thread in a pass. Thread t first takes the blocks of its own share (the
/// t-th of `threads` contiguous runs of blocks), so from one pass to the next it mostly works
/// on the same rows, which are then in its own cache; then, free, it takes what is left of the
/// others' shares, so a helper that the operating system has not scheduled yet costs nothing.
const BLOCKS_PER_THREAD: usize = 4;
const MAX_BLOCKS: usize = MAX_THREADS * BLOCKS_PER_THREAD;
/// Spins of a waiting helper before it parks (some tens of microseconds: longer than the
/// serial work between two passes of a step, shorter than a scheduler tick).
const SPINS: u32 = 1 << 13;

/// One pass as the helpers see it: the closure (lifetime erased; rule 3) and the blocks (block
/// b is rows `bounds[b]..bounds[b + 1]`).
#[derive(Clone, Copy)]
struct Job {
    f: *const (dyn Fn(usize) + Sync),
    blocks: usize,
    bounds: [usize; MAX_BLOCKS + 1],
    /// Threads sharing the pass: thread t's share is blocks `share(t)`.
    threads: usize,
}

impl Job {
    /// The blocks of thread t's share.
    fn share(&self, t: usize) -> std::ops::Range<usize> {
        t * self.blocks / self.threads..(t + 1) * self.blocks / self.threads
    }
}

fn noop(_: usize) {}
/// The job before the first pass (never run: helpers run only a published pass).
const NOOP: &(dyn Fn(usize) + Sync) = &noop;

/// The next block of a share, tagged with its pass: pass in the high 40 bits, block in the low 24.
const BLOCK_BITS: u32 = 24;

struct Shared {
    /// Even: pass `state / 2` is published. Odd: the job is being rewritten, keep off.
    state: AtomicU64,
    /// Helpers between their check of `state` and leaving the pass (they may be reading `job`).
    inside: AtomicUsize,
    /// The next block of each thread's share of the current pass (tagged, see `BLOCK_BITS`).
    next: [AtomicU64; MAX_THREADS],
    /// Blocks of the current pass that are finished.
    finished: AtomicUsize,
    exit: AtomicBool,
    /// A helper's task panicked (the pass then panics on the calling thread).
    panicked: AtomicBool,
    job: UnsafeCell<Job>,
}

// SAFETY: `job` is written only by the calling thread while `state` is odd and no helper is
// `inside`, and read by helpers only while they are `inside` and `state` is even and unchanged
// (the handshake in `Team::rows` and `helper`).
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

impl Shared {
    /// Takes the next block of pass `pass` for thread `me`, from its own share while any is
    /// left, then from the others'; runs it; returns whether it did.
    fn take(&self, job: &Job, pass: u64, me: usize) -> bool {
        (0..job.threads).any(|k| self.take_from(job, pass, (me + k) % job.threads))
    }

    /// Takes the next block of thread t's share of pass `pass`, if any is left; runs it.
    fn take_from(&self, job: &Job, pass: u64, t: usize) -> bool {
        let next = &self.next[t];
        let end = job.share(t).end;
        let mut v = next.load(Acquire);
        loop {
            let (p, b) = (v >> BLOCK_BITS, (v & ((1 << BLOCK_BITS) - 1)) as usize);
            if p != pass || b >= end {
                return false;
            }
            match next.compare_exchange_weak(v, v + 1, AcqRel, Acquire) {
                Ok(_) => {
                    // SAFETY: rule 3: the pass has not returned, since this block is not
                    // finished yet.
                    let f = unsafe { &*job.f };
                    let ok = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        (job.bounds[b]..job.bounds[b + 1]).for_each(f);
                    }));
                    if ok.is_err() {
                        self.panicked.store(true, Relaxed);
                    }
                    self.finished.fetch_add(1, Release);
                    return true;
                }
                Err(cur) => v = cur,
            }
        }
    }
}

/// The threads that share a run's row passes: the calling thread plus `helpers`.
pub(super) struct Team {
    shared: Arc<Shared>,
    helpers: Vec<JoinHandle<()>>,
    /// Passes published so far.
    pass: std::cell::Cell<u64>,
}

impl Team {
    /// A team of `threads` threads (1: no helper, every pass serial).
    pub(super) fn new(threads: usize) -> Self {
        let n = threads.clamp(1, MAX_THREADS);
        let shared = Arc::new(Shared {
            state: AtomicU64::new(0),
            inside: AtomicUsize::new(0),
            next: [const { AtomicU64::new(0) }; MAX_THREADS],
            finished: AtomicUsize::new(0),
            exit: AtomicBool::new(false),
            panicked: AtomicBool::new(false),
            job: UnsafeCell::new(Job {
                f: NOOP as *const _,
                blocks: 0,
                bounds: [0; MAX_BLOCKS + 1],
                threads: 1,
            }),
        });
        let helpers = (1..n)
            .map_while(|t| {
                let sh = Arc::clone(&shared);
                std::thread::Builder::new()
                    .name(format!("granava-rows-{t}"))
                    .spawn(move || helper(&sh, t))
                    .ok()
            })
            .collect();
        Self {
            shared,
            helpers,
            pass: std::cell::Cell::new(0),
        }
    }

    /// Threads of the team.
    pub(super) fn threads(&self) -> usize {
        self.helpers.len() + 1
    }

    /// Runs `f(j)` for rows `j0..j1`, split between the team when there are at least
    /// `PAR_MIN_CELLS` active cells: contiguous blocks of rows of about equal work, by `cum`
    /// (cumulative active cells before each row, `cum.len() > j1`). Each row's results depend
    /// only on the row, never on the split, so any thread count gives the same bits.
    pub(super) fn rows<F: Fn(usize) + Sync>(
        &self,
        j0: usize,
        j1: usize,
        cum: &[usize],
        cells: usize,
        f: F,
    ) {
        let n = j1.saturating_sub(j0);
        if n == 0 {
            return;
        }
        if self.helpers.is_empty() || n < 2 || cells < PAR_MIN_CELLS {
            (j0..j1).for_each(f);
            return;
        }
        let blocks = (self.threads() * BLOCKS_PER_THREAD).min(n);
        let mut bounds = [j1; MAX_BLOCKS + 1];
        bounds[0] = j0;
        let (w0, w1) = (cum[j0], cum[j1]);
        for b in 1..blocks {
            let target = w0 + (w1 - w0) * b / blocks;
            // The first row whose cumulative work reaches the target; rows without work
            // (halo and face rows) go with their neighbours.
            bounds[b] = (j0 + cum[j0..j1].partition_point(|w| *w < target)).max(bounds[b - 1]);
        }
        let sh = &*self.shared;
        let pass = self.pass.get() + 1;
        self.pass.set(pass);
        // Keep helpers off the job while it is rewritten: odd state, then wait until none is
        // inside (a helper enters, then checks the state: SeqCst on both sides).
        sh.state.store(2 * pass - 1, SeqCst);
        let mut spins = 0u32;
        while sh.inside.load(SeqCst) != 0 {
            // A helper inside copies one small struct; yield if the scheduler has paused it.
            spins = spins.saturating_add(1);
            if spins < SPINS {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        let fr: &(dyn Fn(usize) + Sync) = &f;
        // SAFETY: the state is odd and no helper is inside, so nothing reads `job`.
        unsafe {
            *sh.job.get() = Job {
                // Lifetime erased; rule 3: this call returns only when every block is done.
                f: std::mem::transmute::<
                    *const (dyn Fn(usize) + Sync + '_),
                    *const (dyn Fn(usize) + Sync),
                >(fr as *const _),
                blocks,
                bounds,
                threads: self.threads(),
            };
        }
        sh.finished.store(0, Relaxed);
        // SAFETY: as above; the calling thread reads its own write.
        let job = unsafe { *sh.job.get() };
        for (t, next) in sh.next.iter().enumerate().take(job.threads) {
            next.store(pass << BLOCK_BITS | job.share(t).start as u64, Release);
        }
        sh.state.store(2 * pass, SeqCst);
        for h in &self.helpers {
            h.thread().unpark();
        }
        while sh.take(&job, pass, 0) {}
        spins = 0;
        while sh.finished.load(Acquire) < blocks {
            spins = spins.saturating_add(1);
            if spins < SPINS {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        if sh.panicked.load(Relaxed) {
            panic!("a row task of the solver panicked on a helper thread");
        }
    }
}

/// The loop of helper `me` (the calling thread is 0): wait for a published pass, take its
/// blocks while any are left.
fn helper(sh: &Shared, me: usize) {
    let mut done_pass = 0u64;
    let mut spins = 0u32;
    loop {
        if sh.exit.load(Acquire) {
            return;
        }
        let st = sh.state.load(Acquire);
        if st.is_multiple_of(2) && st / 2 != done_pass {
            sh.inside.fetch_add(1, SeqCst);
            let st2 = sh.state.load(SeqCst);
            if st2 == st {
                // SAFETY: inside, with the pass still published: the job is not rewritten
                // until this helper leaves.
                let job = unsafe { *sh.job.get() };
                sh.inside.fetch_sub(1, SeqCst);
                while sh.take(&job, st / 2, me) {}
                done_pass = st / 2;
                spins = 0;
                continue;
            }
            sh.inside.fetch_sub(1, SeqCst);
        }
        spins = spins.saturating_add(1);
        if spins < SPINS {
            std::hint::spin_loop();
        } else {
            std::thread::park_timeout(Duration::from_millis(1));
        }
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        self.shared.exit.store(true, Release);
        for h in self.helpers.drain(..) {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

/// A raw pointer into a grid-sized array, for parallel tasks that each write their own rows.
pub(super) struct Sp<T> {
    ptr: *mut T,
    len: usize,
}

impl<T> Clone for Sp<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Sp<T> {}

// SAFETY: the module's contract: tasks of one pass get disjoint rows of an array that is not
// otherwise borrowed.
unsafe impl<T: Send> Send for Sp<T> {}
unsafe impl<T: Send> Sync for Sp<T> {}

impl<T> Sp<T> {
    pub(super) fn new(v: &mut [T]) -> Self {
        Self {
            ptr: v.as_mut_ptr(),
            len: v.len(),
        }
    }

    /// `len` elements from `start`.
    ///
    /// # Safety
    /// The module's contract: no two live slices may overlap, and the array must outlive them.
    #[allow(clippy::mut_from_ref)]
    #[inline(always)]
    pub(super) unsafe fn slice(&self, start: usize, len: usize) -> &mut [T] {
        assert!(start + len <= self.len);
        // SAFETY: in bounds (checked); disjointness is the caller's promise.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), len) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU32, Ordering};

    /// Every row is done exactly once, whatever the team size and the weights, and the pass
    /// returns only when all are done.
    #[test]
    fn each_row_once() {
        for threads in [1, 2, 3, 5] {
            let team = Team::new(threads);
            let ny = 40;
            // Uneven work: heavy rows at one end, empty ones in the middle.
            let w: Vec<usize> = (0..ny)
                .map(|j| if j % 7 == 3 { 0 } else { j * j })
                .collect();
            let mut cum = vec![0; ny + 1];
            for j in 0..ny {
                cum[j + 1] = cum[j] + w[j];
            }
            for (j0, j1) in [(0, ny), (3, 17), (10, 11), (5, 5)] {
                let hits: Vec<AtomicU32> = (0..ny).map(|_| AtomicU32::new(0)).collect();
                team.rows(j0, j1, &cum, 10 * PAR_MIN_CELLS, |j| {
                    hits[j].fetch_add(1, Ordering::Relaxed);
                });
                for (j, h) in hits.iter().enumerate() {
                    let want = u32::from((j0..j1).contains(&j));
                    assert_eq!(
                        h.load(Ordering::Relaxed),
                        want,
                        "{threads} threads, row {j}"
                    );
                }
            }
        }
    }
}
