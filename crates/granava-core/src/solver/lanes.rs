//! Four numbers at once (`wide::f64x4`: one AVX register on granava's x86-64-v3 build, two SSE2
//! registers on the baseline build, NEON on aarch64), for the solver's four-lane loops: the
//! interior faces (`kernel::interior_faces`) and the cell update (`step`'s `CellUpdate::row`).
//!
//! Those loops do the scalar code's operations in its order, each lane with IEEE arithmetic
//! without fused multiply-adds, and turn its branches into selects, which copy bits: so every
//! lane has the bits the scalar code gives it. `max` and `min` are `physics::select`'s in each
//! lane (`max4`, `min4`). This file imports nothing of the solver.

pub(super) use crate::physics::select::{max4 as max, min4 as min};
pub(super) use wide::f64x4;

/// Four consecutive values of `s` from `i`.
///
/// # Safety
/// `i + 4 <= s.len()`.
#[inline(always)]
pub(super) unsafe fn load(s: &[f64], i: usize) -> f64x4 {
    debug_assert!(i + 4 <= s.len());
    // SAFETY: the caller's contract; `read_unaligned` needs no alignment.
    f64x4::from_array(unsafe { s.as_ptr().add(i).cast::<[f64; 4]>().read_unaligned() })
}

/// Four flags of `s` from `i` as one word: byte l is flag i + l, 0 or 1.
///
/// # Safety
/// `i + 4 <= s.len()`.
#[inline(always)]
pub(super) unsafe fn flags(s: &[bool], i: usize) -> u32 {
    debug_assert!(i + 4 <= s.len());
    // SAFETY: the caller's contract; a bool is one byte, 0 or 1.
    u32::from_le_bytes(unsafe { s.as_ptr().add(i).cast::<[u8; 4]>().read_unaligned() })
}

/// The lanes whose byte of a `flags` word is 1, as a mask.
#[inline(always)]
pub(super) fn flag_mask(word: u32) -> f64x4 {
    let lane = |l: u32| {
        if word >> (8 * l) & 1 != 0 {
            f64::from_bits(u64::MAX)
        } else {
            0.0
        }
    };
    f64x4::from_array([lane(0), lane(1), lane(2), lane(3)])
}

/// The columns of four rows of four numbers `s[i..i + 4]` (four fluxes: their fields m, ml,
/// mr, t), a vector each: a 4 × 4 transpose.
#[inline(always)]
pub(super) fn columns(s: &[[f64; 4]], i: usize) -> [f64x4; 4] {
    let rows: &[[f64; 4]; 4] = s[i..i + 4].try_into().expect("four rows");
    f64x4::transpose(rows.map(f64x4::from_array))
}

/// Four rows of four numbers from their columns (the inverse of `columns`).
#[inline(always)]
pub(super) fn rows(columns: [f64x4; 4]) -> [[f64; 4]; 4] {
    f64x4::transpose(columns).map(f64x4::to_array)
}

/// Four consecutive values of `s` from `i`, bounds checked.
#[inline(always)]
pub(super) fn four(s: &[f64], i: usize) -> f64x4 {
    f64x4::from_array(s[i..i + 4].try_into().expect("four values"))
}

/// Stores four lanes into `s[i..i + 4]`.
#[inline(always)]
pub(super) fn put(s: &mut [f64], i: usize, x: f64x4) {
    s[i..i + 4].copy_from_slice(x.as_array());
}
