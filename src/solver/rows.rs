//! Row-parallel passes over grid-sized arrays: `for_rows` runs a closure per row, and `Sp` lets
//! its tasks write their own rows of arrays they share.
//!
//! # Safety contract
//! The one `unsafe` operation is `Sp::slice`. It is sound because every use keeps these rules:
//! 1. an `Sp` is made by `Sp::new` from a `&mut` borrow of the whole array, inside one pass, and
//!    dropped at the end of that pass; nothing else reads or writes the array meanwhile;
//! 2. the task for row j slices only what belongs to row j (its cells `j·nx..(j+1)·nx`, its face
//!    row, or element j of a per-row array), and `for_rows` hands each j to exactly one task;
//!
//! so no two live slices overlap. Each use site states only which rows are its own, with a
//! `// SAFETY:` line pointing here.

use rayon::prelude::*;

/// Below this many active cells a pass runs on the calling thread (rayon's fork-join costs
/// more). Measured on avaKot (5,400 active cells on average): 4,000 runs it 1.3× faster on 2
/// cores than the former 20,000 (docs/speed-accuracy.md).
pub const PAR_MIN_CELLS: usize = 4000;
/// Cells per parallel task, roughly.
const TASK_CELLS: usize = 1500;

/// Runs `f(j)` for rows `j0..j1`, in parallel when there is enough work. Each row's results
/// depend only on the row, never on the split, so any thread count gives the same bits.
pub(super) fn for_rows<F: Fn(usize) + Sync + Send>(j0: usize, j1: usize, cells: usize, f: F) {
    let n = j1.saturating_sub(j0);
    if n == 0 {
        return;
    }
    if n < 2 || cells < PAR_MIN_CELLS || rayon::current_num_threads() < 2 {
        (j0..j1).for_each(f);
    } else {
        let per_row = cells.div_ceil(n).max(1);
        let min_len = TASK_CELLS.div_ceil(per_row).max(1);
        (j0..j1).into_par_iter().with_min_len(min_len).for_each(f);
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
