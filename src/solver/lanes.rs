//! Four faces or four cells at once (`wide::f64x4`: one AVX register on granava's x86-64-v3
//! build, two SSE2 registers on the baseline build): the interior face kernel here, and the
//! loads and stores of `step`'s cell update (`flux_fields`: four fluxes as the vectors of their
//! fields, a 4 × 4 transpose).
//!
//! `kernel::interior_flux` is a chain of branches (a dry pair, the bed cut, the four cases of
//! HLL, the static-face rule, the upwind tangential momentum), so the compiler keeps it scalar:
//! one square root and one division at a time. Here every case is computed in every lane and
//! the one the scalar kernel takes is selected. Each lane does the scalar kernel's operations in
//! its order, IEEE arithmetic without fused multiply-adds, and a select copies bits: every lane
//! gives the bits of `kernel::face_flux_o` on its face (test
//! `kernel::tests::four_lane_faces_are_the_scalar_faces_bit_for_bit`). Its callers' checks
//! (four interior faces; every index in its arrays) are its contract.

use super::kernel::{Dir, Flux, Slopes, View};
pub(super) use wide::f64x4;

/// Four consecutive values of `s` from `i`.
///
/// # Safety
/// `i + 4 <= s.len()`.
#[inline(always)]
unsafe fn load(s: &[f64], i: usize) -> f64x4 {
    debug_assert!(i + 4 <= s.len());
    // SAFETY: the caller's contract; `read_unaligned` needs no alignment.
    f64x4::from_array(unsafe { s.as_ptr().add(i).cast::<[f64; 4]>().read_unaligned() })
}

/// Four flags of `s` from `i` as one word: byte l is flag i + l, 0 or 1.
///
/// # Safety
/// `i + 4 <= s.len()`.
#[inline(always)]
unsafe fn flags(s: &[bool], i: usize) -> u32 {
    debug_assert!(i + 4 <= s.len());
    // SAFETY: the caller's contract; a bool is one byte, 0 or 1.
    u32::from_le_bytes(unsafe { s.as_ptr().add(i).cast::<[u8; 4]>().read_unaligned() })
}

/// `b` where it is larger than `a`, else `a`: `physics::select::max` in each lane.
#[inline(always)]
pub(super) fn max(a: f64x4, b: f64x4) -> f64x4 {
    b.simd_gt(a).select(b, a)
}

/// `b` where it is smaller than `a`, else `a`: `physics::select::min` in each lane.
#[inline(always)]
fn min(a: f64x4, b: f64x4) -> f64x4 {
    b.simd_lt(a).select(b, a)
}

/// Whether the four cells from `a` and the four from `b` are all dry: their fluxes are zero.
///
/// # Safety
/// `a + 4` and `b + 4` are at most `v.hw.len()`.
#[inline(always)]
pub(super) unsafe fn all_dry(v: &View, a: usize, b: usize) -> bool {
    // SAFETY: the caller's contract.
    let (ha, hb) = unsafe { (load(v.hw, a), load(v.hw, b)) };
    let zero = f64x4::splat(0.0);
    (ha.simd_eq(zero) & hb.simd_eq(zero)).all()
}

/// The fluxes through the interior faces `f..f + 4` between cells `a + l` (behind) and
/// `b + l` (ahead), l = 0..4, and the largest wave speed of each.
///
/// # Safety
/// The four faces are `INTERIOR`; `f + 4` is at most the lengths of the face arrays of `d`;
/// `a + 4` and `b + 4` are at most the lengths of every cell array of `v`, `d` and `sl` that
/// order `SECOND` reads.
#[inline(always)]
pub(super) unsafe fn interior_faces<const SECOND: bool>(
    v: &View,
    d: &Dir,
    sl: &Slopes,
    f: usize,
    a: usize,
    b: usize,
) -> ([Flux; 4], f64x4) {
    let zero = f64x4::splat(0.0);
    let half = f64x4::splat(0.5);
    // SAFETY (of every read below): the caller's contract.
    let slopes = |c: usize| unsafe {
        if SECOND {
            (load(sl.h, c), load(sl.e, c), load(sl.u, c), load(sl.t, c))
        } else {
            (zero, load(sl.e, c), zero, zero)
        }
    };
    let (sha, sea, sua, sta) = slopes(a);
    let (shb, seb, sub, stb) = slopes(b);
    let (ha, hb) = unsafe { (load(v.hw, a), load(v.hw, b)) };
    let (bed_a, bed_b) = unsafe { (load(v.bed, a), load(v.bed, b)) };
    let stretch = unsafe { load(&d.faces.stretch, f) };
    let k = unsafe { load(&d.faces.k, f) };

    // `kernel::hydrostatic`.
    let hl = ha + half * sha;
    let hr = hb - half * shb;
    let zl = ha.simd_gt(zero).select(half * (sea - sha), zero);
    let dz = (bed_b - bed_a) * stretch;
    let zr = dz - hb.simd_gt(zero).select(half * (seb - shb), zero);
    let zs = max(zl, zr);
    let hls = max(hl + zl - zs, zero);
    let hrs = max(hr + zr - zs, zero);

    let (ua, ta, ub, tb) = unsafe { (load(v.un, a), load(v.ut, a), load(v.un, b), load(v.ut, b)) };
    let (ul, tl) = (ua + half * sua, ta + half * sta);
    let (ur, tr) = (ub - half * sub, tb - half * stb);

    // `kernel::hll(hls, ul, hrs, ur, k)`.
    let (dry_l, dry_r) = (hls.simd_le(zero), hrs.simd_le(zero));
    let two = f64x4::splat(2.0);
    let cl = (k * hls).sqrt();
    let cr = (k * hrs).sqrt();
    let s_lo = dry_l.select(ur - two * cr, dry_r.select(ul - cl, min(ul - cl, ur - cr)));
    let s_hi = dry_l.select(ur + cr, dry_r.select(ul + two * cl, max(ul + cl, ur + cr)));
    let fl = (hls * ul, hls * ul * ul + half * k * hls * hls);
    let fr = (hrs * ur, hrs * ur * ur + half * k * hrs * hrs);
    let s = max(s_lo.abs(), s_hi.abs());
    let inv = f64x4::splat(1.0) / (s_hi - s_lo);
    let star = (
        (s_hi * fl.0 - s_lo * fr.0 + s_lo * s_hi * (hrs - hls)) * inv,
        (s_hi * fl.1 - s_lo * fr.1 + s_lo * s_hi * (hrs * ur - hls * ul)) * inv,
    );
    let (right, left) = (s_lo.simd_ge(zero), s_hi.simd_le(zero));
    let pick = |l: f64x4, r: f64x4, st: f64x4| right.select(l, left.select(r, st));
    let both_dry = dry_l & dry_r;
    let fm = both_dry.select(zero, pick(fl.0, fr.0, star.0));
    let fq = both_dry.select(zero, pick(fl.1, fr.1, star.1));
    let s = both_dry.select(zero, s);

    // The moving face of `kernel::interior_flux`.
    let (ka, kb) = unsafe { (load(d.kcell, a), load(d.kcell, b)) };
    let mut m = fm;
    let mut ml = fq + half * (ka * hl * hl - k * hls * hls);
    let mut mr = fq + half * (kb * hr * hr - k * hrs * hrs);
    let mut t = fm * fm.simd_gt(zero).select(tl, tr);

    // The static-face rule, where both cells of a face are still.
    let still = unsafe { flags(v.still, a) & flags(v.still, b) };
    if still != 0 {
        let lane = |l: u32| {
            if still >> (8 * l) & 1 != 0 {
                f64::from_bits(u64::MAX)
            } else {
                0.0
            }
        };
        let both_still = f64x4::from_array([lane(0), lane(1), lane(2), lane(3)]);
        let jump = hb - ha + dz;
        let held = both_still & (k.sqrt() * jump.abs()).simd_le(f64x4::splat(v.static_limit));
        m = held.select(zero, m);
        ml = held.select(half * ka * hl * hl, ml);
        mr = held.select(half * kb * hr * hr, mr);
        t = held.select(zero, t);
    }

    // Two dry cells exchange nothing (`kernel::face_flux_o`).
    let dry = ha.simd_eq(zero) & hb.simd_eq(zero);
    let fields = [m, ml, mr, t].map(|x| dry.select(zero, x));
    // Their wave speed is zero already: a dry cell's limited depth is zero, and so are both
    // cut depths.
    (f64x4::transpose(fields).map(bytemuck::cast), s)
}

/// The fields (m, ml, mr, t) of the four fluxes `s[i..i + 4]`, a vector each.
#[inline(always)]
pub(super) fn flux_fields(s: &[Flux], i: usize) -> [f64x4; 4] {
    let four: &[Flux; 4] = s[i..i + 4].try_into().expect("four fluxes");
    f64x4::transpose(four.map(bytemuck::cast))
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
