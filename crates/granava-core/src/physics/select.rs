//! The larger and the smaller of two numbers by one compare and one select.
//!
//! `f64::max` and `f64::min` must return the other argument where one is NaN. On x86-64 that
//! costs an unordered compare and a blend beside the `maxsd` or `minsd` (two instructions with
//! AVX, granava's x86-64-v3 build; four without: and, andn and or), and the face kernel,
//! the statistics and the friction laws take a dozen of them per cell. These give the same bits
//! as std for every pair of numbers, signed zeros included (equal arguments give `a`, as std's
//! does here; the test below holds them to it), and differ only where `a` is NaN: they return
//! NaN there, where std returns `b`. A NaN in the state then travels on to the step's
//! finiteness check instead of being dropped on the way.
//!
//! `max4` and `min4` are the same in each of four lanes, for the solver's four-lane loops.

use wide::f64x4;

/// `b` where it is larger than `a`, else `a` (so `a` where they are equal or either is NaN).
#[inline(always)]
pub fn max(a: f64, b: f64) -> f64 {
    if b > a { b } else { a }
}

/// `b` where it is smaller than `a`, else `a` (so `a` where they are equal or either is NaN).
#[inline(always)]
pub fn min(a: f64, b: f64) -> f64 {
    if b < a { b } else { a }
}

/// `max` in each of four lanes. With AVX this is one `vmaxpd b, a`, which is defined as
/// exactly that (b where b > a, else a: a where they are equal or either is NaN); written as a
/// compare and a select, a store of its result over `a`'s own memory becomes a masked store,
/// which is slow on AMD's cores.
#[inline(always)]
pub fn max4(a: f64x4, b: f64x4) -> f64x4 {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
    {
        use std::arch::x86_64::{__m256d, _mm256_max_pd};
        let (a, b): (__m256d, __m256d) = (bytemuck::cast(a), bytemuck::cast(b));
        // SAFETY: this code is compiled only where the build enables AVX (the `cfg` above).
        bytemuck::cast(unsafe { _mm256_max_pd(b, a) })
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx")))]
    {
        b.simd_gt(a).select(b, a)
    }
}

/// `min` in each of four lanes (with AVX one `vminpd b, a`: b where b < a, else a).
#[inline(always)]
pub fn min4(a: f64x4, b: f64x4) -> f64x4 {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx"))]
    {
        use std::arch::x86_64::{__m256d, _mm256_min_pd};
        let (a, b): (__m256d, __m256d) = (bytemuck::cast(a), bytemuck::cast(b));
        // SAFETY: this code is compiled only where the build enables AVX (the `cfg` above).
        bytemuck::cast(unsafe { _mm256_min_pd(b, a) })
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx")))]
    {
        b.simd_lt(a).select(b, a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::hint::black_box;

    /// Every pair of a set of numbers with both zeros, the infinities, subnormals and values
    /// that differ in the last bit: the same bits as `f64::max` and `f64::min` (run-time
    /// values, so that what is compared is the instructions, not constant folding); where `a`
    /// is NaN, NaN.
    #[test]
    fn max_and_min_are_std_for_numbers_and_keep_a_nan_first_argument() {
        let one_up = f64::from_bits(1.0f64.to_bits() + 1);
        let v = [
            0.0,
            -0.0,
            1.0,
            one_up,
            -1.0,
            f64::MIN_POSITIVE / 4.0,
            -f64::MIN_POSITIVE / 4.0,
            f64::MAX,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        for a in v {
            for b in v {
                let (x, y) = (black_box(a), black_box(b));
                if a.is_nan() {
                    assert!(max(x, y).is_nan() && min(x, y).is_nan(), "{a} {b}");
                    continue;
                }
                assert_eq!(max(x, y).to_bits(), x.max(y).to_bits(), "max({a:?}, {b:?})");
                assert_eq!(min(x, y).to_bits(), x.min(y).to_bits(), "min({a:?}, {b:?})");
            }
        }
    }

    /// `max4` and `min4` are `max` and `min` in each lane, NaN first arguments included.
    #[test]
    fn lanes_are_the_scalar_max_and_min() {
        let v = [
            0.0,
            -0.0,
            1.0,
            f64::from_bits(1.0f64.to_bits() + 1),
            -1.0,
            f64::MIN_POSITIVE / 4.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            -f64::NAN,
        ];
        for a in v {
            for b in v {
                let (x, y) = (f64x4::splat(black_box(a)), f64x4::splat(black_box(b)));
                let bits = |z: f64x4| z.to_array().map(f64::to_bits);
                assert_eq!(
                    bits(max4(x, y)),
                    [max(a, b).to_bits(); 4],
                    "max({a:?}, {b:?})"
                );
                assert_eq!(
                    bits(min4(x, y)),
                    [min(a, b).to_bits(); 4],
                    "min({a:?}, {b:?})"
                );
            }
        }
    }
}
