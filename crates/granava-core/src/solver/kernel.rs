//! The finite-volume kernel: reconstruction (hydrostatic, wet/dry: only here), the HLL flux, and
//! the cell update. See `metric` for the equations.
//!
//! Per face the well-balanced hydrostatic reconstruction of Audusse et al. (2004) is used, in its
//! second-order form for the free surface in both orders: η = H + z̃ is limited with minmod, and
//! the bed seen from each side of a face is η_side − H_side. This is what keeps gravity right for
//! thin layers on steep slopes (Δz ≫ H, where the first-order reconstruction loses most of the
//! driving force), while a lake at rest still gives zero fluxes to round-off.

use super::lanes::{self, f64x4};
use super::metric::{FaceSet, INTERIOR, LEFT_INSIDE, Metric, OUTSIDE, RIGHT_INSIDE};
use crate::physics::select::{max, min};

/// Conserved fields on the grid (H in m, q in m²/s).
#[derive(Clone, Debug)]
pub struct Fields {
    pub h: Vec<f64>,
    pub qx: Vec<f64>,
    pub qy: Vec<f64>,
}

impl Fields {
    pub fn zeros(n: usize) -> Self {
        Self {
            h: vec![0.0; n],
            qx: vec![0.0; n],
            qy: vec![0.0; n],
        }
    }
}

/// Fluxes through one face: mass, normal momentum as seen by the left and by the right cell
/// (they differ by the well-balancing correction), tangential momentum. Laid out as four
/// numbers (`repr(C)`, `Pod`), so that four faces are one 4 × 4 block for `lanes`.
#[derive(Clone, Copy, Debug, Default, bytemuck::Zeroable, bytemuck::Pod)]
#[repr(C)]
pub struct Flux {
    pub m: f64,
    pub ml: f64,
    pub mr: f64,
    pub t: f64,
}

impl Flux {
    /// `n` zero fluxes in zeroed memory: the pages of a large grid are then touched only where
    /// the flow goes, not all of them when a run starts (as `vec![Flux::default(); n]` does).
    pub fn zeros(n: usize) -> Vec<Flux> {
        bytemuck::zeroed_vec(n)
    }
}

/// Inclusive-exclusive cell box [i0, i1) × [j0, j1) where work is done.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Bbox {
    pub i0: usize,
    pub i1: usize,
    pub j0: usize,
    pub j1: usize,
}

impl Bbox {
    pub fn is_empty(&self) -> bool {
        self.i0 >= self.i1 || self.j0 >= self.j1
    }
    pub fn cells(&self) -> usize {
        if self.is_empty() {
            0
        } else {
            (self.i1 - self.i0) * (self.j1 - self.j0)
        }
    }
}

/// What one sweep direction needs: faces, strides, normal/tangential momenta and cell k.
pub struct Dir<'a> {
    pub faces: &'a FaceSet,
    /// Cell index step along the direction.
    pub cstride: usize,
    /// Face index step along the direction.
    pub fstride: usize,
    pub kcell: &'a [f64],
}

/// Read-only view of the primitive state for a sweep: depth that may flow (0 below H_min) and
/// the velocity components normal and tangential to the faces of the sweep.
pub struct View<'a> {
    pub hw: &'a [f64],
    pub un: &'a [f64],
    pub ut: &'a [f64],
    pub bed: &'a [f64],
    pub second_order: bool,
    /// √g · μ_rest · Δx: a face between two resting cells whose free-surface jump Δη̃ satisfies
    /// √k·|Δη̃| below this carries no mass (see `face_flux`).
    pub static_limit: f64,
    /// Cells without momentum at the start of the step.
    pub still: &'a [bool],
}

impl View<'_> {
    /// # Safety
    /// `c < self.hw.len()`.
    #[inline(always)]
    unsafe fn depth(&self, c: usize) -> f64 {
        // SAFETY: the caller's contract.
        unsafe { at(self.hw, c) }
    }
    /// # Safety
    /// `c` is below the lengths of `un` and `ut`.
    #[inline(always)]
    unsafe fn vel(&self, c: usize) -> (f64, f64) {
        // SAFETY: the caller's contract.
        unsafe { (at(self.un, c), at(self.ut, c)) }
    }
}

/// `s[i]` without the bounds check: the face kernel reads some twenty arrays per face, and
/// checking each index cost 8 % of the solver's instructions on avaKot. Its callers'
/// indices are checked once per row instead (`faces_row`) or once per face (`face_flux`).
///
/// # Safety
/// `i < s.len()`.
#[inline(always)]
unsafe fn at<T: Copy>(s: &[T], i: usize) -> T {
    debug_assert!(i < s.len());
    // SAFETY: the caller's contract.
    unsafe { *s.get_unchecked(i) }
}

/// The cells and the faces that every array the face kernel of order `SECOND` reads holds:
/// what it may read unchecked.
fn lengths<const SECOND: bool>(v: &View, d: &Dir, sl: &Slopes) -> (usize, usize) {
    let f = d.faces;
    let first = [v.hw, v.un, v.ut, v.bed, d.kcell, sl.e].map(<[f64]>::len);
    let second = if SECOND {
        [sl.h, sl.u, sl.t].map(<[f64]>::len)
    } else {
        [usize::MAX; 3]
    };
    let cells = first
        .into_iter()
        .chain(second)
        .fold(v.still.len(), usize::min);
    (cells, f.kind.len().min(f.k.len()).min(f.stretch.len()))
}

/// Primitive variables of one row: flowing depth (0 below the per-cell threshold) and velocity.
#[inline]
pub fn primitives_row(
    h: &[f64],
    qx: &[f64],
    qy: &[f64],
    thr: &[f64],
    hw: &mut [f64],
    u: &mut [f64],
    v: &mut [f64],
) {
    for i in 0..h.len() {
        if h[i] >= thr[i] {
            let inv = 1.0 / h[i];
            hw[i] = h[i];
            u[i] = qx[i] * inv;
            v[i] = qy[i] * inv;
        } else {
            hw[i] = 0.0;
            u[i] = 0.0;
            v[i] = 0.0;
        }
    }
}

/// HLL flux of the 1-D system (H, Hu) with pressure ½kH², and the largest wave speed.
#[inline(always)]
fn hll(hl: f64, ul: f64, hr: f64, ur: f64, k: f64) -> (f64, f64, f64) {
    if hl <= 0.0 && hr <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let cl = (k * hl).sqrt();
    let cr = (k * hr).sqrt();
    let (sl, sr) = if hl <= 0.0 {
        (ur - 2.0 * cr, ur + cr)
    } else if hr <= 0.0 {
        (ul - cl, ul + 2.0 * cl)
    } else {
        (min(ul - cl, ur - cr), max(ul + cl, ur + cr))
    };
    let fl = (hl * ul, hl * ul * ul + 0.5 * k * hl * hl);
    let fr = (hr * ur, hr * ur * ur + 0.5 * k * hr * hr);
    let smax = max(sl.abs(), sr.abs());
    if sl >= 0.0 {
        (fl.0, fl.1, smax)
    } else if sr <= 0.0 {
        (fr.0, fr.1, smax)
    } else {
        let inv = 1.0 / (sr - sl);
        (
            (sr * fl.0 - sl * fr.0 + sl * sr * (hr - hl)) * inv,
            (sr * fl.1 - sl * fr.1 + sl * sr * (hr * ur - hl * ul)) * inv,
            smax,
        )
    }
}

/// Limited slopes of the cells along one sweep direction, precomputed once per stage:
/// σ_H, σ_η, σ_un, σ_ut (grid-sized; only the cells around the active region are valid).
#[derive(Clone, Debug)]
pub struct SlopeSet {
    pub h: Vec<f64>,
    pub e: Vec<f64>,
    pub u: Vec<f64>,
    pub t: Vec<f64>,
}

impl SlopeSet {
    pub fn zeros(n: usize) -> Self {
        Self {
            h: vec![0.0; n],
            e: vec![0.0; n],
            u: vec![0.0; n],
            t: vec![0.0; n],
        }
    }
}

/// Read-only view of a direction's slopes.
#[derive(Clone, Copy)]
pub struct Slopes<'a> {
    pub h: &'a [f64],
    pub e: &'a [f64],
    pub u: &'a [f64],
    pub t: &'a [f64],
    pub second_order: bool,
}

impl Slopes<'_> {
    #[inline(always)]
    pub fn get(&self, c: usize) -> (f64, f64, f64, f64) {
        if self.second_order {
            (self.h[c], self.e[c], self.u[c], self.t[c])
        } else {
            (0.0, self.e[c], 0.0, 0.0)
        }
    }

    /// `get` with the order known at compile time (`SECOND` must equal `second_order`).
    ///
    /// # Safety
    /// `c < self.e.len()`, and below the lengths of `h`, `u` and `t` when `SECOND`.
    #[inline(always)]
    unsafe fn get_o<const SECOND: bool>(&self, c: usize) -> (f64, f64, f64, f64) {
        // SAFETY: the caller's contract.
        unsafe {
            if SECOND {
                (at(self.h, c), at(self.e, c), at(self.u, c), at(self.t, c))
            } else {
                (0.0, at(self.e, c), 0.0, 0.0)
            }
        }
    }
}

/// Minmod without branches: 0 where `a` and `b` differ in sign or one is zero, else the one of
/// smaller magnitude.
#[inline(always)]
fn minmod_bf(a: f64, b: f64) -> f64 {
    let m = if a.abs() < b.abs() { a } else { b };
    if a * b <= 0.0 { 0.0 } else { m }
}

/// Whether every face kind of `kinds` is `INTERIOR`. Every other kind is non-zero, so that is
/// whether their OR is zero, taken eight bytes at a time: a row of faces is about 20 long on
/// avaKot, too short for the compiler's vector loop, and a byte at a time cost 1 % of a run.
#[inline(always)]
fn all_interior(kinds: &[u8]) -> bool {
    const _: () = assert!(INTERIOR == 0 && LEFT_INSIDE != 0 && RIGHT_INSIDE != 0 && OUTSIDE != 0);
    let word = |b: &[u8]| u64::from_ne_bytes(b.try_into().unwrap_or([u8::MAX; 8]));
    let n = kinds.len();
    if n < 8 {
        return kinds.iter().fold(0, |a, k| a | k) == INTERIOR;
    }
    // The last word overlaps the chunks where n is not a multiple of 8.
    let chunks = kinds.chunks_exact(8).fold(0, |a, c| a | word(c));
    chunks | word(&kinds[n - 8..]) == 0
}

/// The one-sided differences of H of cell k of a stretch of cells (`h`: the stretch, behind,
/// itself and ahead), and its limited free-surface slope σ_η (`b`: the beds, `s`: the stretches
/// of the faces behind and ahead).
#[inline(always)]
fn eta_slope(h: [&[f64]; 3], b: [&[f64]; 3], s: [&[f64]; 2], k: usize) -> (f64, f64, f64) {
    let (dhl, dhr) = (h[1][k] - h[0][k], h[2][k] - h[1][k]);
    let del = dhl + (b[1][k] - b[0][k]) * s[0][k];
    let der = dhr + (b[2][k] - b[1][k]) * s[1][k];
    (dhl, dhr, minmod_bf(del, der))
}

/// Slopes of cells `lo..hi` of one row: `frow0 + i` is the face behind cell i of the row, the
/// face ahead is `fstride` further. Outputs are the row's slices (index i): minmod of the two
/// one-sided differences of H, η̃ = H + z̃, u_n and u_t, without branches: a missing neighbour is
/// replaced by the cell itself, which gives exact zero differences. In first order only σ_η is written: σ_H, σ_un and σ_ut are zero
/// there, and the arrays, zero from their allocation, are never written in a first-order run.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn slopes_row(
    v: &View,
    d: &Dir,
    crow0: usize,
    frow0: usize,
    lo: usize,
    hi: usize,
    oh: &mut [f64],
    oe: &mut [f64],
    ou: &mut [f64],
    ot: &mut [f64],
) {
    if v.second_order {
        slopes_row_o::<true>(v, d, crow0, frow0, lo, hi, oh, oe, ou, ot)
    } else {
        slopes_row_o::<false>(v, d, crow0, frow0, lo, hi, oh, oe, ou, ot)
    }
}

/// `slopes_row` in order `SECOND`: one contiguous loop (`slopes_interior`) where every face of
/// `lo..hi` is interior. Else the cells at either end with a face at an edge or NODATA take the
/// per-cell path (`slope_cell`), so that a row reaching the grid's edges still runs its
/// interior stretch as one loop when every face there is interior; else that stretch is per
/// cell too.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn slopes_row_o<const SECOND: bool>(
    v: &View,
    d: &Dir,
    crow0: usize,
    frow0: usize,
    lo: usize,
    hi: usize,
    oh: &mut [f64],
    oe: &mut [f64],
    ou: &mut [f64],
    ot: &mut [f64],
) {
    let kind = &d.faces.kind;
    let fs = d.fstride;
    let interior = |a: usize, b: usize| {
        all_interior(&kind[frow0 + a..frow0 + b])
            && all_interior(&kind[frow0 + fs + a..frow0 + fs + b])
    };
    if lo >= hi {
        return;
    }
    if interior(lo, hi) {
        return slopes_interior::<SECOND>(v, d, crow0, frow0, lo, hi, oh, oe, ou, ot);
    }
    let inner = |i: usize| kind[frow0 + i] == INTERIOR && kind[frow0 + fs + i] == INTERIOR;
    let (mut a, mut b) = (lo, hi);
    while a < b && !inner(a) {
        slope_cell::<SECOND>(v, d, crow0, frow0, a, oh, oe, ou, ot);
        a += 1;
    }
    while a < b && !inner(b - 1) {
        slope_cell::<SECOND>(v, d, crow0, frow0, b - 1, oh, oe, ou, ot);
        b -= 1;
    }
    if a < b && interior(a, b) {
        slopes_interior::<SECOND>(v, d, crow0, frow0, a, b, oh, oe, ou, ot);
    } else {
        for i in a..b {
            slope_cell::<SECOND>(v, d, crow0, frow0, i, oh, oe, ou, ot);
        }
    }
}

/// The slopes of cells `lo..hi` (`lo < hi`) of a row whose faces behind and ahead are all
/// interior: the neighbours are c ∓ cs, so the loop runs over contiguous slices (no gathers,
/// vectorisable) with the arithmetic of `slope_cell`.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
#[inline(always)]
fn slopes_interior<const SECOND: bool>(
    v: &View,
    d: &Dir,
    crow0: usize,
    frow0: usize,
    lo: usize,
    hi: usize,
    oh: &mut [f64],
    oe: &mut [f64],
    ou: &mut [f64],
    ot: &mut [f64],
) {
    let stretch = &d.faces.stretch;
    let cs = d.cstride;
    let (hw, bed, un, ut) = (v.hw, v.bed, v.un, v.ut);
    let n = hi - lo;
    let c0 = crow0 + lo;
    let (f0, f1) = (frow0 + lo, frow0 + d.fstride + lo);
    let (hl, hc, hr) = (&hw[c0 - cs..][..n], &hw[c0..][..n], &hw[c0 + cs..][..n]);
    let (bl, bc, br) = (&bed[c0 - cs..][..n], &bed[c0..][..n], &bed[c0 + cs..][..n]);
    let (sl, sr) = (&stretch[f0..][..n], &stretch[f1..][..n]);
    let oe = &mut oe[lo..hi];
    let (h3, b3, s2) = ([hl, hc, hr], [bl, bc, br], [sl, sr]);
    if SECOND {
        // One loop for the four slopes: each input is loaded once, and a row (about 20
        // cells on avaKot) pays one loop's set-up, not four.
        let (ul, uc, ur) = (&un[c0 - cs..][..n], &un[c0..][..n], &un[c0 + cs..][..n]);
        let (tl, tc, tr) = (&ut[c0 - cs..][..n], &ut[c0..][..n], &ut[c0 + cs..][..n]);
        let (oh, ou, ot) = (&mut oh[lo..hi], &mut ou[lo..hi], &mut ot[lo..hi]);
        for k in 0..n {
            let (dhl, dhr, e) = eta_slope(h3, b3, s2, k);
            oe[k] = e;
            oh[k] = minmod_bf(dhl, dhr);
            ou[k] = minmod_bf(uc[k] - ul[k], ur[k] - uc[k]);
            ot[k] = minmod_bf(tc[k] - tl[k], tr[k] - tc[k]);
        }
    } else {
        for k in 0..n {
            oe[k] = eta_slope(h3, b3, s2, k).2;
        }
    }
}

/// The slopes of cell i of a row, any faces: a neighbour behind a face that is not interior
/// is replaced by the cell itself.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn slope_cell<const SECOND: bool>(
    v: &View,
    d: &Dir,
    crow0: usize,
    frow0: usize,
    i: usize,
    oh: &mut [f64],
    oe: &mut [f64],
    ou: &mut [f64],
    ot: &mut [f64],
) {
    let (kind, stretch, cs) = (&d.faces.kind, &d.faces.stretch, d.cstride);
    let (hw, bed, un, ut) = (v.hw, v.bed, v.un, v.ut);
    let c = crow0 + i;
    let fl = frow0 + i;
    let fr = fl + d.fstride;
    let l = if kind[fl] == INTERIOR { c - cs } else { c };
    let r = if kind[fr] == INTERIOR { c + cs } else { c };
    let (hl, hc, hr) = (hw[l], hw[c], hw[r]);
    let (bl, bc, br) = (bed[l], bed[c], bed[r]);
    let dhl = hc - hl;
    let dhr = hr - hc;
    let del = dhl + (bc - bl) * stretch[fl];
    let der = dhr + (br - bc) * stretch[fr];
    oe[i] = minmod_bf(del, der);
    if SECOND {
        oh[i] = minmod_bf(dhl, dhr);
        let (ul, uc, ur) = (un[l], un[c], un[r]);
        let (tl, tc, tr) = (ut[l], ut[c], ut[r]);
        ou[i] = minmod_bf(uc - ul, ur - uc);
        ot[i] = minmod_bf(tc - tl, tr - tc);
    }
}

/// Flux through face `f` between cells `a` (behind) and `b` (ahead), from the precomputed
/// limited slopes; returns it and the largest wave speed there.
#[inline(always)]
pub fn face_flux(v: &View, d: &Dir, sl: &Slopes, f: usize, a: usize, b: usize) -> (Flux, f64) {
    if sl.second_order {
        face_flux_checked::<true>(v, d, sl, f, a, b)
    } else {
        face_flux_checked::<false>(v, d, sl, f, a, b)
    }
}

/// `face_flux_o` after checking its contract: panics where an index is out of bounds, as
/// indexing would (`a` and `b` only where the face's kind reads them). Out of line: in the
/// face passes only the faces at the grid's edges come here.
#[inline(never)]
fn face_flux_checked<const SECOND: bool>(
    v: &View,
    d: &Dir,
    sl: &Slopes,
    f: usize,
    a: usize,
    b: usize,
) -> (Flux, f64) {
    let kind = d.faces.kind[f];
    let reads_a = matches!(kind, INTERIOR | LEFT_INSIDE);
    let reads_b = matches!(kind, INTERIOR | RIGHT_INSIDE);
    let (cells, faces) = lengths::<SECOND>(v, d, sl);
    assert!(
        f < faces && (!reads_a || a < cells) && (!reads_b || b < cells),
        "face kernel: face {f} between cells {a} and {b}, outside arrays of {cells} cells and {faces} faces"
    );
    // SAFETY: f, and the cells the kind reads, are below the lengths just checked.
    unsafe { face_flux_o::<SECOND>(v, d, sl, f, a, b) }
}

/// `face_flux` with the order known at compile time (`SECOND == sl.second_order`).
///
/// # Safety
/// `f` is below the lengths of the face arrays of `d`; `a` where the face's kind is `INTERIOR`
/// or `LEFT_INSIDE`, and `b` where it is `INTERIOR` or `RIGHT_INSIDE`, are below the lengths of
/// every cell array of `v`, `d` and `sl` that order `SECOND` reads (`lengths`).
#[inline(always)]
unsafe fn face_flux_o<const SECOND: bool>(
    v: &View,
    d: &Dir,
    sl: &Slopes,
    f: usize,
    a: usize,
    b: usize,
) -> (Flux, f64) {
    // SAFETY: the caller's contract; `a` and `b` are read only for the kinds it covers.
    unsafe {
        let kind = at(&d.faces.kind, f);
        match kind {
            // Two dry cells exchange nothing, whatever their neighbours (the limited slopes
            // vanish).
            INTERIOR if v.depth(a) == 0.0 && v.depth(b) == 0.0 => (Flux::default(), 0.0),
            INTERIOR => interior_flux::<SECOND>(v, d, sl, f, a, b),
            LEFT_INSIDE | RIGHT_INSIDE => boundary_flux::<SECOND>(v, d, sl, kind, a, b),
            _ => {
                debug_assert_eq!(kind, OUTSIDE);
                (Flux::default(), 0.0)
            }
        }
    }
}

/// Flux through the interior face `f` between cells `a` and `b`, not both dry: the
/// hydrostatic reconstruction, HLL, and the static-face rule.
///
/// # Safety
/// As for `face_flux_o`, `a` and `b` included.
#[inline(always)]
unsafe fn interior_flux<const SECOND: bool>(
    v: &View,
    d: &Dir,
    sl: &Slopes,
    f: usize,
    a: usize,
    b: usize,
) -> (Flux, f64) {
    // SAFETY (of every unchecked read below): the caller's contract.
    let (sha, sea, sua, sta) = unsafe { sl.get_o::<SECOND>(a) };
    let (shb, seb, sub, stb) = unsafe { sl.get_o::<SECOND>(b) };
    let (hl, hr, hls, hrs) = unsafe { hydrostatic(v, d, f, a, b, (sha, sea), (shb, seb)) };
    let ((ua, ta), (ub, tb)) = unsafe { (v.vel(a), v.vel(b)) };
    let (ul, tl) = (ua + 0.5 * sua, ta + 0.5 * sta);
    let (ur, tr) = (ub - 0.5 * sub, tb - 0.5 * stb);
    let k = unsafe { at(&d.faces.k, f) };
    let (fm, fq, s) = hll(hls, ul, hrs, ur, k);
    let (ka, kb) = unsafe { (at(d.kcell, a), at(d.kcell, b)) };
    // Material at rest on both sides stays put unless the free-surface slope across the
    // face, k|Δη̃|/Δx (the force per unit mass pushing it), exceeds the yield of the
    // friction law at rest, g cosθ μ_rest/√(1+s²/(1+t²)) = √(g k) μ_rest. Such a face carries
    // no mass, and each side feels only its own hydrostatic pressure, so a resting
    // column is pushed by its own (limited) surface slope −k̄ H σ_η/Δx and the implicit
    // friction decides whether it moves. Otherwise HLL's numerical diffusion at zero
    // velocity, and the averaged pressure it applies to the thin edge cells of a pile,
    // would spread a pile that friction holds.
    if unsafe { at(v.still, a) && at(v.still, b) } {
        let jump = unsafe {
            v.depth(b) - v.depth(a) + (at(v.bed, b) - at(v.bed, a)) * at(&d.faces.stretch, f)
        };
        if k.sqrt() * jump.abs() <= v.static_limit {
            return (
                Flux {
                    m: 0.0,
                    ml: 0.5 * ka * hl * hl,
                    mr: 0.5 * kb * hr * hr,
                    t: 0.0,
                },
                s,
            );
        }
    }
    let ft = fm * if fm > 0.0 { tl } else { tr };
    (
        Flux {
            m: fm,
            ml: fq + 0.5 * (ka * hl * hl - k * hls * hls),
            mr: fq + 0.5 * (kb * hr * hr - k * hrs * hrs),
            t: ft,
        },
        s,
    )
}

/// Whether the four cells from `a` and the four from `b` are all dry: their fluxes are zero.
///
/// # Safety
/// `a + 4` and `b + 4` are at most `v.hw.len()`.
#[inline(always)]
unsafe fn all_dry(v: &View, a: usize, b: usize) -> bool {
    // SAFETY: the caller's contract.
    let (ha, hb) = unsafe { (lanes::load(v.hw, a), lanes::load(v.hw, b)) };
    let zero = f64x4::splat(0.0);
    (ha.simd_eq(zero) & hb.simd_eq(zero)).all()
}

/// The fluxes through the interior faces `f..f + 4` between cells `a + l` (behind) and
/// `b + l` (ahead), l = 0..4, and the largest wave speed of each: `interior_flux` in four
/// lanes. The scalar kernel is a chain of branches (a dry pair, the cut at the higher face bed,
/// the four cases of HLL, the static-face rule, the upwind tangential momentum), which the
/// compiler keeps scalar: one square root and one division at a time. Here every case is
/// computed in every lane and the one the scalar kernel takes is selected, each with the scalar
/// operations in their order (`lanes`): every lane has the bits of `face_flux_o` on its face
/// (test `four_lane_faces_are_the_scalar_faces_bit_for_bit`).
///
/// # Safety
/// The four faces are `INTERIOR`; `f + 4` is at most the lengths of the face arrays of `d`;
/// `a + 4` and `b + 4` are at most the lengths of every cell array of `v`, `d` and `sl` that
/// order `SECOND` reads.
#[inline(always)]
unsafe fn interior_faces<const SECOND: bool>(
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
            (
                lanes::load(sl.h, c),
                lanes::load(sl.e, c),
                lanes::load(sl.u, c),
                lanes::load(sl.t, c),
            )
        } else {
            (zero, lanes::load(sl.e, c), zero, zero)
        }
    };
    let (sha, sea, sua, sta) = slopes(a);
    let (shb, seb, sub, stb) = slopes(b);
    let (ha, hb) = unsafe { (lanes::load(v.hw, a), lanes::load(v.hw, b)) };
    let (bed_a, bed_b) = unsafe { (lanes::load(v.bed, a), lanes::load(v.bed, b)) };
    let stretch = unsafe { lanes::load(&d.faces.stretch, f) };
    let k = unsafe { lanes::load(&d.faces.k, f) };

    // `hydrostatic`.
    let hl = ha + half * sha;
    let hr = hb - half * shb;
    let zl = ha.simd_gt(zero).select(half * (sea - sha), zero);
    let dz = (bed_b - bed_a) * stretch;
    let zr = dz - hb.simd_gt(zero).select(half * (seb - shb), zero);
    let zs = lanes::max(zl, zr);
    let hls = lanes::max(hl + zl - zs, zero);
    let hrs = lanes::max(hr + zr - zs, zero);

    let (ua, ta, ub, tb) = unsafe {
        (
            lanes::load(v.un, a),
            lanes::load(v.ut, a),
            lanes::load(v.un, b),
            lanes::load(v.ut, b),
        )
    };
    let (ul, tl) = (ua + half * sua, ta + half * sta);
    let (ur, tr) = (ub - half * sub, tb - half * stb);

    // `hll(hls, ul, hrs, ur, k)`.
    let (dry_l, dry_r) = (hls.simd_le(zero), hrs.simd_le(zero));
    let two = f64x4::splat(2.0);
    let cl = (k * hls).sqrt();
    let cr = (k * hrs).sqrt();
    let s_lo = dry_l.select(
        ur - two * cr,
        dry_r.select(ul - cl, lanes::min(ul - cl, ur - cr)),
    );
    let s_hi = dry_l.select(
        ur + cr,
        dry_r.select(ul + two * cl, lanes::max(ul + cl, ur + cr)),
    );
    let fl = (hls * ul, hls * ul * ul + half * k * hls * hls);
    let fr = (hrs * ur, hrs * ur * ur + half * k * hrs * hrs);
    let s = lanes::max(s_lo.abs(), s_hi.abs());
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

    // The moving face of `interior_flux`.
    let (ka, kb) = unsafe { (lanes::load(d.kcell, a), lanes::load(d.kcell, b)) };
    let mut m = fm;
    let mut ml = fq + half * (ka * hl * hl - k * hls * hls);
    let mut mr = fq + half * (kb * hr * hr - k * hrs * hrs);
    let mut t = fm * fm.simd_gt(zero).select(tl, tr);

    // The static-face rule, where both cells of a face are still.
    let still = unsafe { lanes::flags(v.still, a) & lanes::flags(v.still, b) };
    if still != 0 {
        let both_still = lanes::flag_mask(still);
        let jump = hb - ha + dz;
        let held = both_still & (k.sqrt() * jump.abs()).simd_le(f64x4::splat(v.static_limit));
        m = held.select(zero, m);
        ml = held.select(half * ka * hl * hl, ml);
        mr = held.select(half * kb * hr * hr, mr);
        t = held.select(zero, t);
    }

    // Two dry cells exchange nothing (`face_flux_o`).
    let dry = ha.simd_eq(zero) & hb.simd_eq(zero);
    let fields = [m, ml, mr, t].map(|x| dry.select(zero, x));
    // Their wave speed is zero already: a dry cell's limited depth is zero, and so are both
    // cut depths.
    (lanes::rows(fields).map(bytemuck::cast), s)
}

/// The hydrostatic reconstruction at interior face `f` between cells `a` and `b`, from their
/// limited slopes (σ_H, σ_η): the face depths (H_l, H_r) of the limited H, and the depths
/// (H_l*, H_r*) cut at the higher of the two face beds, 0 ≤ H* ≤ H.
///
/// # Safety
/// As for `face_flux_o`, `a` and `b` included.
#[inline(always)]
unsafe fn hydrostatic(
    v: &View,
    d: &Dir,
    f: usize,
    a: usize,
    b: usize,
    (sha, sea): (f64, f64),
    (shb, seb): (f64, f64),
) -> (f64, f64, f64, f64) {
    // SAFETY (of every unchecked read below): the caller's contract.
    let (ha, hb) = unsafe { (v.depth(a), v.depth(b)) };
    let hl = ha + 0.5 * sha;
    let hr = hb - 0.5 * shb;
    // Bed on each side, relative to a's centre, in stretched units. A dry cell shows its
    // own centre bed: its limited free-surface slope would put its face bed level with
    // the midpoint surface of a wet neighbour above it, and dam a thin layer in place
    // on a slope (no mass flux, the layer kept moving against a wall). A lake shore is
    // still held: the wet cell's own surface slope is zero there.
    let zl = if ha > 0.0 { 0.5 * (sea - sha) } else { 0.0 };
    let zr = unsafe { (at(v.bed, b) - at(v.bed, a)) * at(&d.faces.stretch, f) }
        - if hb > 0.0 { 0.5 * (seb - shb) } else { 0.0 };
    let zs = max(zl, zr);
    let hls = max(hl + zl - zs, 0.0);
    let hrs = max(hr + zr - zs, 0.0);
    (hl, hr, hls, hrs)
}

/// Flux through a DEM-edge or NODATA face of `kind` (`LEFT_INSIDE`: `a` is inside, or
/// `RIGHT_INSIDE`: `b` is inside).
///
/// # Safety
/// As for `face_flux_o`.
#[inline(always)]
unsafe fn boundary_flux<const SECOND: bool>(
    v: &View,
    d: &Dir,
    sl: &Slopes,
    kind: u8,
    a: usize,
    b: usize,
) -> (Flux, f64) {
    // Open where the flow leaves, wall where it would enter: the ghost mirrors the inside
    // state, with the normal velocity reflected unless it points out.
    let (c, out_sign) = if kind == LEFT_INSIDE {
        (a, 1.0)
    } else {
        (b, -1.0)
    };
    // SAFETY (of every unchecked read below): the caller's contract; `c` is `a` only for a
    // LEFT_INSIDE face.
    let hc = unsafe { v.depth(c) };
    if hc == 0.0 {
        // A dry inside cell: hll of two dry states.
        return (Flux::default(), 0.0);
    }
    let (sh, _, su, _) = unsafe { sl.get_o::<SECOND>(c) };
    let hs = hc + out_sign * 0.5 * sh;
    let (u, t) = unsafe { v.vel(c) };
    let us = u + out_sign * 0.5 * su;
    let ug = if us * out_sign > 0.0 { us } else { -us };
    let k = unsafe { at(d.kcell, c) };
    let (fm, fq, s) = if kind == LEFT_INSIDE {
        hll(hs, us, hs, ug, k)
    } else {
        hll(hs, ug, hs, us, k)
    };
    (
        Flux {
            m: fm,
            ml: fq,
            mr: fq,
            t: fm * t,
        },
        s,
    )
}

/// Outflow rate through a boundary face (positive out of the domain), per metre of face.
#[inline(always)]
pub fn boundary_outflow(kind: u8, m: f64) -> f64 {
    match kind {
        LEFT_INSIDE => m,
        RIGHT_INSIDE => -m,
        _ => 0.0,
    }
}

/// The two sweep directions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    /// x-faces of cell row j: face index j·(nx+1) + i, between cells (i−1, j) and (i, j).
    X,
    /// y-faces of face row j: face index j·nx + i, between cells (i, j−1) and (i, j).
    Y,
}

/// Fluxes through the faces `faces` (column indices) of face row j along `axis` (`out` is the
/// row's face slice); returns the largest wave speed and the outflow rate per metre of face.
pub fn faces_row(
    m: &Metric,
    v: &View,
    sl: &Slopes,
    axis: Axis,
    j: usize,
    faces: std::ops::Range<usize>,
    out: &mut [Flux],
) -> (f64, f64) {
    if sl.second_order {
        faces_row_o::<true>(m, v, sl, axis, j, faces, out)
    } else {
        faces_row_o::<false>(m, v, sl, axis, j, faces, out)
    }
}

#[inline(always)]
fn faces_row_o<const SECOND: bool>(
    m: &Metric,
    v: &View,
    sl: &Slopes,
    axis: Axis,
    j: usize,
    faces: std::ops::Range<usize>,
    out: &mut [Flux],
) -> (f64, f64) {
    let nx = m.nx;
    let (d, frow0) = match axis {
        Axis::X => (
            Dir {
                faces: &m.fx,
                cstride: 1,
                fstride: 1,
                kcell: &m.kx,
            },
            j * (nx + 1),
        ),
        Axis::Y => (
            Dir {
                faces: &m.fy,
                cstride: nx,
                fstride: nx,
                kcell: &m.ky,
            },
            j * nx,
        ),
    };
    let mut smax: f64 = 0.0;
    let mut outflow = 0.0;
    // Checked once for the row: the faces, and the faces whose cells behind (b − stride) and
    // ahead (b) are both in every array. Only faces at the grid's edges (a prefix and a
    // suffix of the row) can lack one of them; those go through the checked `face_flux`.
    if faces.is_empty() {
        return (smax, outflow);
    }
    let (cells, nfaces) = lengths::<SECOND>(v, &d, sl);
    assert!(
        frow0 + faces.end <= nfaces,
        "face kernel: {nfaces} faces, shorter than the {} it reads",
        frow0 + faces.end
    );
    let out = &mut out[..faces.end];
    let inner = d
        .cstride
        .saturating_sub(j * nx)
        .clamp(faces.start, faces.end);
    let outer = cells.saturating_sub(j * nx).clamp(inner, faces.end);
    let mut put = |out: &mut [Flux], i: usize, (fl, s): (Flux, f64)| {
        // SAFETY: f < frow0 + faces.end, checked above.
        outflow += boundary_outflow(unsafe { at(&d.faces.kind, frow0 + i) }, fl.m);
        out[i] = fl;
        smax = max(smax, s);
    };
    let edge = |i: usize| {
        let b = j * nx + i;
        face_flux_checked::<SECOND>(v, &d, sl, frow0 + i, b.wrapping_sub(d.cstride), b)
    };
    for i in faces.start..inner {
        put(out, i, edge(i));
    }
    // SAFETY (of `scalar`): frow0 + i < frow0 + faces.end ≤ the faces' lengths, and the
    // stride ≤ b < `cells` for i in inner..outer: both cells are in every array.
    let scalar = |i: usize| {
        let b = j * nx + i;
        unsafe { face_flux_o::<SECOND>(v, &d, sl, frow0 + i, b - d.cstride, b) }
    };
    // Four faces at a time where all four are interior, as `scalar` would give them; four
    // between dry cells are zero.
    let mut i = inner;
    let mut smax4 = f64x4::splat(0.0);
    while i + 4 <= outer {
        let (f, b) = (frow0 + i, j * nx + i);
        let a = b - d.cstride;
        // SAFETY (of `all_dry` and `interior_faces`): faces f..f + 4 and cells a..a + 4,
        // b..b + 4 are below the lengths checked above (i + 4 ≤ outer).
        if !all_interior(&d.faces.kind[f..f + 4]) {
            (i..i + 4).for_each(|i| put(out, i, scalar(i)));
        } else if unsafe { all_dry(v, a, b) } {
            out[i..i + 4].fill(Flux::default());
        } else {
            let (fl, s) = unsafe { interior_faces::<SECOND>(v, &d, sl, f, a, b) };
            out[i..i + 4].copy_from_slice(&fl);
            smax4 = lanes::max(smax4, s);
        }
        i += 4;
    }
    for i in i..outer {
        put(out, i, scalar(i));
    }
    for i in outer..faces.end {
        put(out, i, edge(i));
    }
    let smax = smax4.to_array().into_iter().fold(smax, max);
    (smax, outflow)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::G;
    use crate::terrain::{GridGeom, Raster};

    const EPS: f64 = f64::EPSILON;

    /// The metric of an `nx` × `ny` grid of cell `dx` with bed `z(i, j)`.
    fn metric(nx: usize, ny: usize, dx: f64, z: impl Fn(usize, usize) -> f64) -> Metric {
        let mut dem = Raster::filled(GridGeom::new(nx, ny, 0.0, 0.0, dx), 0.0);
        for j in 0..ny {
            for i in 0..nx {
                dem.set(i, j, z(i, j));
            }
        }
        Metric::new(&dem)
    }

    fn x_dir(m: &Metric) -> Dir<'_> {
        Dir {
            faces: &m.fx,
            cstride: 1,
            fstride: 1,
            kcell: &m.kx,
        }
    }

    /// A fixed pseudo-random sequence in [0, 1) from `seed` (xorshift64).
    fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn y_dir(m: &Metric) -> Dir<'_> {
        Dir {
            faces: &m.fy,
            cstride: m.nx,
            fstride: m.nx,
            kcell: &m.ky,
        }
    }

    #[test]
    fn hll_of_equal_states_is_the_physical_flux() {
        for k in [G, 4.2] {
            for h in [1e-3, 0.7, 3.0] {
                // Subcritical both ways and supercritical both ways (|u| > √(kH) up to 5.4).
                for u in [0.0, 0.3, -1.2, 8.0, -15.0] {
                    let (fm, fq, s) = hll(h, u, h, u, k);
                    let (em, eq) = (h * u, h * u * u + 0.5 * k * h * h);
                    // sr·F − sl·F over sr − sl: a few roundings of F.
                    assert!(
                        (fm - em).abs() <= 8.0 * EPS * em.abs(),
                        "{h} {u}: {fm} vs {em}"
                    );
                    assert!((fq - eq).abs() <= 8.0 * EPS * eq, "{h} {u}: {fq} vs {eq}");
                    let es = u.abs() + (k * h).sqrt();
                    assert!((s - es).abs() <= 4.0 * EPS * es, "{h} {u}: {s} vs {es}");
                }
            }
        }
        assert_eq!(hll(0.0, 1.0, 0.0, -1.0, G), (0.0, 0.0, 0.0));
    }

    /// Face 1 of a flat 2 × 1 grid (dx = 2 m) between resting columns of 1 m and 1 m + `dh`,
    /// with μ_rest = 0.5: the yield is crossed at a surface jump of μ Δx = 1 m.
    fn two_columns(dh: f64, still: bool) -> Flux {
        let (dx, mu) = (2.0, 0.5);
        let m = metric(2, 1, dx, |_, _| 0.0);
        let hw = [1.0, 1.0 + dh];
        let zero = [0.0; 2];
        let v = View {
            hw: &hw,
            un: &zero,
            ut: &zero,
            bed: &zero,
            second_order: false,
            static_limit: G.sqrt() * mu * dx,
            still: &[still; 2],
        };
        let sl = Slopes {
            h: &zero,
            e: &zero,
            u: &zero,
            t: &zero,
            second_order: false,
        };
        assert_eq!(m.fx.kind[1], INTERIOR);
        face_flux(&v, &x_dir(&m), &sl, 1, 0, 1).0
    }

    /// The face pass, which checks its arrays once per row and reads them unchecked between
    /// the grid's edges, gives every face of every row bit for bit what the checked
    /// `face_flux` gives it: x and y faces, both orders, edge faces included.
    #[test]
    fn faces_row_is_face_flux_on_every_face() {
        let (nx, ny) = (7, 5);
        let m = metric(nx, ny, 2.0, |i, j| 0.3 * (i * i) as f64 + 0.5 * j as f64);
        let n = nx * ny;
        let wave = |k: usize, a: f64| (0..n).map(|c| (a * (c * k % 11) as f64).sin()).collect();
        let hw: Vec<f64> = (0..n)
            .map(|c| {
                if c % 4 == 0 {
                    0.0
                } else {
                    1.0 + (c % 3) as f64
                }
            })
            .collect();
        let (un, ut): (Vec<f64>, Vec<f64>) = (wave(3, 1.7), wave(5, 0.9));
        let (sh, se, su, st): (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) =
            (wave(2, 0.1), wave(7, 0.2), wave(4, 0.3), wave(6, 0.05));
        let bed: Vec<f64> = (0..n).map(|c| (c % nx) as f64).collect();
        let still: Vec<bool> = (0..n).map(|c| c % 5 == 0).collect();
        for second_order in [false, true] {
            let v = View {
                hw: &hw,
                un: &un,
                ut: &ut,
                bed: &bed,
                second_order,
                static_limit: 0.5,
                still: &still,
            };
            let sl = Slopes {
                h: &sh,
                e: &se,
                u: &su,
                t: &st,
                second_order,
            };
            for (axis, rows, width) in [(Axis::X, ny, nx + 1), (Axis::Y, ny + 1, nx)] {
                let d = match axis {
                    Axis::X => x_dir(&m),
                    Axis::Y => Dir {
                        faces: &m.fy,
                        cstride: nx,
                        fstride: nx,
                        kcell: &m.ky,
                    },
                };
                for j in 0..rows {
                    let mut out = vec![Flux::default(); width];
                    faces_row(&m, &v, &sl, axis, j, 0..width, &mut out);
                    for (i, got) in out.iter().enumerate() {
                        let (f, b) = match axis {
                            Axis::X => (j * (nx + 1) + i, j * nx + i),
                            Axis::Y => (j * nx + i, j * nx + i),
                        };
                        let want = face_flux(&v, &d, &sl, f, b.wrapping_sub(d.cstride), b).0;
                        assert_eq!(
                            (got.m, got.ml, got.mr, got.t),
                            (want.m, want.ml, want.mr, want.t),
                            "{axis:?} face row {j}, face {i}, second order {second_order}"
                        );
                    }
                }
            }
        }
    }

    /// The face kernel reads its arrays unchecked after one check per row: a view shorter
    /// than the rows asked for is refused (a panic, as indexing would), never read past.
    #[test]
    #[should_panic(
        expected = "face kernel: face 13 between cells 10 and 11, outside arrays of 11 cells"
    )]
    fn faces_row_refuses_arrays_shorter_than_its_rows() {
        let (nx, ny) = (4, 3);
        let m = metric(nx, ny, 1.0, |i, j| (i + j) as f64);
        let short = vec![1.0; nx * ny - 1];
        let still = vec![false; nx * ny];
        let full = vec![0.0; nx * ny];
        let v = View {
            hw: &short,
            un: &full,
            ut: &full,
            bed: &full,
            second_order: true,
            static_limit: 0.0,
            still: &still,
        };
        let sl = Slopes {
            h: &full,
            e: &full,
            u: &full,
            t: &full,
            second_order: true,
        };
        let mut out = vec![Flux::default(); nx + 1];
        // Face 3 of the last row lies between cells 10 and 11, and `hw` lacks cell 11.
        faces_row(&m, &v, &sl, Axis::X, ny - 1, 0..nx + 1, &mut out);
    }

    #[test]
    fn static_face_below_the_yield_carries_no_mass() {
        let held = two_columns(0.5, true);
        assert_eq!((held.m, held.t), (0.0, 0.0));
        // Each side feels its own hydrostatic pressure only.
        assert_eq!(held.ml, 0.5 * G * 1.0 * 1.0);
        assert_eq!(held.mr, 0.5 * G * 1.5 * 1.5);
        // The rule, not the state, holds it: moving cells, or a jump above the yield, flow
        // from the higher column (b) to the lower (a).
        assert!(two_columns(0.5, false).m < 0.0);
        assert!(two_columns(1.5, true).m < 0.0);
    }

    #[test]
    fn all_interior_is_every_kind_interior() {
        // Every length up to five words, all interior, and each other kind at each position.
        for n in 0..=40 {
            let mut kinds = vec![INTERIOR; n];
            assert!(all_interior(&kinds), "{n} interior faces");
            for p in 0..n {
                for other in [LEFT_INSIDE, RIGHT_INSIDE, OUTSIDE] {
                    kinds[p] = other;
                    assert!(!all_interior(&kinds), "kind {other} at {p} of {n}");
                }
                kinds[p] = INTERIOR;
            }
        }
    }

    #[test]
    fn slopes_rows_are_the_minmod_of_each_cell_in_both_orders() {
        // A rough layer with dry cells on a bed with a NODATA cell, every row of both
        // directions: rows between the grid's edges take the contiguous path, the others the
        // per-cell one; both must give, bit for bit, the definition: minmod of the one-sided
        // differences, a missing neighbour replaced by the cell itself.
        let minmod = |a: f64, b: f64| {
            if a * b <= 0.0 {
                0.0
            } else if a.abs() < b.abs() {
                a
            } else {
                b
            }
        };
        let (nx, ny, dx) = (13, 9, 2.0);
        let mut next = uniform(0x9e37_79b9_7f4a_7c15);
        let z: Vec<f64> = (0..nx * ny).map(|_| 3.0 * next()).collect();
        let hole = 4 * nx + 6;
        let m = metric(nx, ny, dx, |i, j| {
            if j * nx + i == hole {
                f64::NAN
            } else {
                z[j * nx + i]
            }
        });
        let n = nx * ny;
        let hw: Vec<f64> = (0..n)
            .map(|c| {
                let r = next();
                if r < 0.3 || c == hole { 0.0 } else { 2.0 * r }
            })
            .collect();
        let un: Vec<f64> = (0..n).map(|_| 4.0 * next() - 2.0).collect();
        let ut: Vec<f64> = (0..n).map(|_| 4.0 * next() - 2.0).collect();
        let still = vec![false; n];
        for second in [false, true] {
            let v = View {
                hw: &hw,
                un: &un,
                ut: &ut,
                bed: &z,
                second_order: second,
                static_limit: 0.0,
                still: &still,
            };
            let splits: [&[(usize, usize)]; 2] = [&[(0, 1), (1, nx - 1), (nx - 1, nx)], &[(0, nx)]];
            for (split, (d, frow)) in splits
                .into_iter()
                .flat_map(|sp| [(sp, (x_dir(&m), nx + 1)), (sp, (y_dir(&m), nx))])
            {
                let mut out = [vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]];
                // Whole rows, and the edge cells apart: rows between take the contiguous path
                // where no face of theirs touches the grid's edge or the NODATA cell, whole
                // rows after their edge cells are peeled off.
                for j in 0..ny {
                    for &(lo, hi) in split {
                        let r = j * nx..(j + 1) * nx;
                        let [oh, oe, ou, ot] = &mut out;
                        slopes_row(
                            &v,
                            &d,
                            r.start,
                            j * frow,
                            lo,
                            hi,
                            &mut oh[r.clone()],
                            &mut oe[r.clone()],
                            &mut ou[r.clone()],
                            &mut ot[r],
                        );
                    }
                }
                for j in 0..ny {
                    for i in 0..nx {
                        let c = j * nx + i;
                        let (fl, fr) = (j * frow + i, j * frow + i + d.fstride);
                        let k = &d.faces.kind;
                        let l = if k[fl] == INTERIOR { c - d.cstride } else { c };
                        let r = if k[fr] == INTERIOR { c + d.cstride } else { c };
                        let st = &d.faces.stretch;
                        let mm = |s: &[f64]| minmod(s[c] - s[l], s[r] - s[c]);
                        let e = minmod(
                            hw[c] - hw[l] + (z[c] - z[l]) * st[fl],
                            hw[r] - hw[c] + (z[r] - z[c]) * st[fr],
                        );
                        let want = if second {
                            [mm(&hw), e, mm(&un), mm(&ut)]
                        } else {
                            [0.0, e, 0.0, 0.0]
                        };
                        for (q, w) in want.iter().enumerate() {
                            assert_eq!(
                                out[q][c].to_bits(),
                                w.to_bits(),
                                "slope {q} of cell ({i}, {j}), stride {}, second order {second}, {split:?}",
                                d.cstride
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn reconstructed_face_depths_are_not_negative() {
        // A rough layer with dry cells on a rough bed, second order, from a fixed pseudo-random
        // sequence: minmod keeps H ± σ_H/2 ≥ 0, the cut at the higher face bed keeps H* in [0, H].
        let (nx, ny, dx) = (14, 9, 1.5);
        let mut next = uniform(0x2545_f491_4f6c_dd1d);
        let z: Vec<f64> = (0..nx * ny).map(|_| 2.0 * next()).collect();
        let m = metric(nx, ny, dx, |i, j| z[j * nx + i]);
        let hw: Vec<f64> = (0..nx * ny)
            .map(|_| {
                let r = next();
                if r < 0.3 { 0.0 } else { 3.0 * r * r }
            })
            .collect();
        let un: Vec<f64> = (0..nx * ny).map(|_| 4.0 * next() - 2.0).collect();
        let ut: Vec<f64> = (0..nx * ny).map(|_| 4.0 * next() - 2.0).collect();
        let still = vec![false; nx * ny];
        let n = nx * ny;
        let (mut sh, mut se, mut su, mut st) =
            (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let v = View {
            hw: &hw,
            un: &un,
            ut: &ut,
            bed: &z,
            second_order: true,
            static_limit: 0.0,
            still: &still,
        };
        let d = x_dir(&m);
        for j in 0..ny {
            let r0 = j * nx;
            slopes_row(
                &v,
                &d,
                r0,
                j * (nx + 1),
                0,
                nx,
                &mut sh[r0..r0 + nx],
                &mut se[r0..r0 + nx],
                &mut su[r0..r0 + nx],
                &mut st[r0..r0 + nx],
            );
        }
        // H* = (H + z − max z) ≤ H up to the rounding of the sum: a few ulps of the largest
        // depth and stretched bed step.
        let dzt = (0..ny)
            .flat_map(|j| (1..nx).map(move |i| (j, i)))
            .map(|(j, i)| {
                (z[j * nx + i] - z[j * nx + i - 1]).abs() * m.fx.stretch[j * (nx + 1) + i]
            })
            .fold(0.0f64, f64::max);
        let tol = 8.0 * EPS * (3.0 + 2.0 * dzt);
        let sl0 = Slopes {
            h: &sh,
            e: &se,
            u: &su,
            t: &st,
            second_order: true,
        };
        let mut faces = 0;
        for j in 0..ny {
            for i in 1..nx {
                let (f, a, b) = (j * (nx + 1) + i, j * nx + i - 1, j * nx + i);
                let (cells, nfaces) = lengths::<true>(&v, &d, &sl0);
                assert!(b < cells && f < nfaces);
                // SAFETY: a < b < cells and f < nfaces, just checked.
                let (hl, hr, hls, hrs) =
                    unsafe { hydrostatic(&v, &d, f, a, b, (sh[a], se[a]), (sh[b], se[b])) };
                assert!(
                    hl >= 0.0 && hr >= 0.0,
                    "face {f}: limited depths {hl}, {hr}"
                );
                assert!(
                    hls >= 0.0 && hrs >= 0.0,
                    "face {f}: cut depths {hls}, {hrs}"
                );
                assert!(
                    hls <= hl + tol && hrs <= hr + tol,
                    "face {f}: {hls} > {hl} or {hrs} > {hr}"
                );
                faces += 1;
            }
        }
        assert_eq!(faces, ny * (nx - 1));
    }

    /// The face pass computes runs of four interior faces in four lanes (`lanes`): on a grid
    /// where every case of the scalar kernel occurs (runs of dry cells, faces whose cut depth
    /// is zero on one or both sides, resting pairs held by the static-face rule and pairs above
    /// its yield, both signs of every velocity, supercritical faces), every face of both axes
    /// and both orders has the bits `face_flux` gives it, signed zeros included, and the row's
    /// wave speed is the largest of its faces'.
    #[test]
    fn four_lane_faces_are_the_scalar_faces_bit_for_bit() {
        let (nx, ny, dx) = (37, 11, 2.0);
        let n = nx * ny;
        let mut next = uniform(0x9e37_79b9_7f4a_7c15);
        // Steps of the bed up to 1.5 m cut thin layers to zero depth at some faces.
        let z: Vec<f64> = (0..n).map(|_| (3.0 * next()).floor() * 0.5).collect();
        let m = metric(nx, ny, dx, |i, j| z[j * nx + i]);
        let hw: Vec<f64> = (0..n)
            .map(|c| {
                // Dry columns 5–11 (two whole chunks of dry pairs in the x rows), then depths
                // from a few levels, so that resting neighbours often differ by less than the
                // yield's jump and sometimes by more.
                if (5..12).contains(&(c % nx)) {
                    return 0.0;
                }
                let r = next();
                [0.0, 0.05, 1.0, 1.02, 1.3, 2.5][(6.0 * r) as usize % 6]
            })
            .collect();
        let vel = |next: &mut dyn FnMut() -> f64| 24.0 * next() - 12.0;
        let un: Vec<f64> = (0..n)
            .map(|c| if hw[c] > 0.0 { vel(&mut next) } else { 0.0 })
            .collect();
        let ut: Vec<f64> = (0..n)
            .map(|c| if hw[c] > 0.0 { vel(&mut next) } else { 0.0 })
            .collect();
        let still: Vec<bool> = (0..n).map(|_| next() < 0.5).collect();
        let bits = |x: &Flux| [x.m, x.ml, x.mr, x.t].map(f64::to_bits);
        let mut faces = [0usize; 3];
        for second_order in [false, true] {
            let v = View {
                hw: &hw,
                un: &un,
                ut: &ut,
                bed: &z,
                second_order,
                static_limit: 1.0,
                still: &still,
            };
            for (axis, rows, width) in [(Axis::X, ny, nx + 1), (Axis::Y, ny + 1, nx)] {
                let d = match axis {
                    Axis::X => x_dir(&m),
                    Axis::Y => y_dir(&m),
                };
                let (mut sh, mut se, mut su, mut st) =
                    (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
                for j in 0..ny {
                    let (r0, f0) = match axis {
                        Axis::X => (j * nx, j * (nx + 1)),
                        Axis::Y => (j * nx, j * nx),
                    };
                    slopes_row(
                        &v,
                        &d,
                        r0,
                        f0,
                        0,
                        nx,
                        &mut sh[r0..r0 + nx],
                        &mut se[r0..r0 + nx],
                        &mut su[r0..r0 + nx],
                        &mut st[r0..r0 + nx],
                    );
                }
                let sl = Slopes {
                    h: &sh,
                    e: &se,
                    u: &su,
                    t: &st,
                    second_order,
                };
                for j in 0..rows {
                    let mut out = vec![Flux::default(); width];
                    let (smax, _) = faces_row(&m, &v, &sl, axis, j, 0..width, &mut out);
                    let mut want_smax: f64 = 0.0;
                    for (i, got) in out.iter().enumerate() {
                        let (f, b) = match axis {
                            Axis::X => (j * (nx + 1) + i, j * nx + i),
                            Axis::Y => (j * nx + i, j * nx + i),
                        };
                        let a = b.wrapping_sub(d.cstride);
                        let (want, s) = face_flux(&v, &d, &sl, f, a, b);
                        want_smax = max(want_smax, s);
                        assert_eq!(
                            bits(got),
                            bits(&want),
                            "{axis:?} face row {j}, face {i}, second order {second_order}: \
                             {got:?} vs {want:?}"
                        );
                        if d.faces.kind[f] == INTERIOR {
                            let jump = hw[b] - hw[a] + (z[b] - z[a]) * d.faces.stretch[f];
                            let wet = hw[a] + hw[b] > 0.0;
                            let held = wet
                                && still[a]
                                && still[b]
                                && d.faces.k[f].sqrt() * jump.abs() <= v.static_limit;
                            faces[usize::from(wet) + usize::from(held)] += 1;
                        }
                    }
                    assert_eq!(smax.to_bits(), want_smax.to_bits(), "{axis:?} row {j}");
                    // The lanes alone, from every face of the row that starts four interior
                    // ones: each lane's wave speed too.
                    for i in 0..width.saturating_sub(3) {
                        let (f, b) = match axis {
                            Axis::X => (j * (nx + 1) + i, j * nx + i),
                            Axis::Y => (j * nx + i, j * nx + i),
                        };
                        let Some(a) = b.checked_sub(d.cstride) else {
                            continue;
                        };
                        if b + 4 > n || d.faces.kind[f..f + 4].iter().any(|&k| k != INTERIOR) {
                            continue;
                        }
                        // SAFETY: four interior faces, and cells a..a + 4, b..b + 4 of the
                        // grid's arrays, just checked.
                        let (got, s4) = unsafe {
                            if second_order {
                                interior_faces::<true>(&v, &d, &sl, f, a, b)
                            } else {
                                interior_faces::<false>(&v, &d, &sl, f, a, b)
                            }
                        };
                        for (l, (got, s4)) in got.iter().zip(s4.to_array()).enumerate() {
                            let (want, s) = face_flux(&v, &d, &sl, f + l, a + l, b + l);
                            assert_eq!(bits(got), bits(&want), "{axis:?} face {}", f + l);
                            assert_eq!(s4.to_bits(), s.to_bits(), "{axis:?} face {}", f + l);
                        }
                    }
                }
            }
        }
        // Each kind of face occurs: dry pairs, flowing faces, and faces held at rest.
        assert!(
            faces.iter().all(|&c| c > 20),
            "dry, flowing, held: {faces:?}"
        );
    }
}
