//! The end of each step, per row: the implicit friction (`friction_row`) and the statistics
//! (`stats_row`: peaks, arrival, finiteness and divergence checks, volumes, kinetic energy, the
//! wet extent), either fused into the last update pass or as a pass of their own; then their
//! reduction in row order and the checks.

use super::curvature::Curvature;
use super::kernel::Fields;
use super::lanes::{self, f64x4, four, put};
use super::metric::Metric;
use super::rows::Sp;
use super::{Precision, Sim, SolverError};
use crate::physics::coulomb::Coulomb;
use crate::physics::granular::{GranularLaw, c1_of_nu};
use crate::physics::resistance::drag_momentum;
use crate::physics::select::{max, max4};
use crate::physics::voellmy::Voellmy;
use crate::physics::{BasalLanes, BasalState, Friction, FrictionLaw, G};
use crate::scene::Scene;

/// Statistics of one row, then of the region (`Sim::sum_rows`).
pub(super) struct Stats {
    pub(super) volume: f64,
    pub(super) at_rest_volume: f64,
    /// Volume (m³) of the cells faster than the stop speed (`Scene::stop_speed_m_s`).
    pub(super) moving_volume: f64,
    pub(super) ke: f64,
    pub(super) max_speed: f64,
    pub(super) max_depth: f64,
    pub(super) front: f64,
    /// First and last column holding material.
    pub(super) wet: Option<(usize, usize)>,
    /// First and last live column (flowing, or with momentum: `region.rs`).
    pub(super) live: Option<(usize, usize)>,
    /// The first cell of the row whose state is bad, and how.
    pub(super) bad: Option<(usize, Bad)>,
}

/// What makes a cell's state an error of the run (`Sim::bad_cell_error`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Bad {
    /// NaN or infinite depth or momentum.
    NonFinite,
    /// Faster (m/s) than `numerics.max_speed_m_s`.
    TooFast(f64),
    /// A negative depth (m): the scheme's positivity broke.
    Negative(f64),
}

impl Stats {
    pub(super) fn empty() -> Self {
        Self {
            volume: 0.0,
            at_rest_volume: 0.0,
            moving_volume: 0.0,
            ke: 0.0,
            max_speed: 0.0,
            max_depth: 0.0,
            front: f64::NAN,
            wet: None,
            live: None,
            bad: None,
        }
    }
}

/// Everything the friction + statistics of one row need (read-only).
pub(super) struct RowCtx<'a> {
    m: &'a Metric,
    law: &'a Friction,
    thr: &'a [f64],
    thal: Option<&'a [f64]>,
    area: f64,
    rho: f64,
    front_h: f64,
    max_speed: f64,
    /// A cell faster than this (m/s) is moving (`Scene::stop_speed_m_s`).
    stop_speed: f64,
    /// Time and step count after the step (for arrival and rest).
    t: f64,
    steps: usize,
    /// H·ν per cell (ν = n∞/n_b) when snowballs form, for c1 in the friction law.
    n: Option<&'a [f64]>,
    cs0: f64,
    d_ratio: f64,
    /// The bed's curvature, with `numerics.curvature`.
    curv: Option<&'a Curvature>,
    /// The forest, with `[[resistance]]`.
    res: Option<ResCtx>,
    /// ΣK per cell, with snowballs (`snow::memo_k_sum`).
    memo: Option<MemoCtx<'a>>,
}

/// Row access to the cells' ΣK memo (`snow::memo_k_sum`: each row written only by its own task)
/// and the law it memoises.
#[derive(Clone, Copy)]
pub(super) struct MemoCtx<'a> {
    pub(super) c1: Sp<f64>,
    pub(super) ks: Sp<f64>,
    pub(super) law: &'a GranularLaw,
}

/// The forest's drag coefficients (`Sim::res`: each row written only by its own task) and the
/// depth and speed that destroy it.
#[derive(Clone, Copy)]
pub(super) struct ResCtx {
    c: Sp<f64>,
    depth_m: f64,
    speed_m_s: f64,
}

/// Output arrays of the statistics pass.
#[derive(Clone, Copy)]
pub(super) struct StatPtrs {
    pd: Sp<f64>,
    ps: Sp<f64>,
    pp: Sp<f64>,
    ar: Sp<f64>,
    sp: Sp<f64>,
    rows: Sp<Stats>,
}

/// Cells `lo..hi` of a row of the state as `prec` holds them (`Precision::hold`).
#[inline]
pub(super) fn hold(
    prec: Precision,
    lo: usize,
    hi: usize,
    hr: &mut [f64],
    qxr: &mut [f64],
    qyr: &mut [f64],
) {
    if prec != Precision::F64 && lo < hi {
        prec.hold(&mut hr[lo..hi]);
        prec.hold(&mut qxr[lo..hi]);
        prec.hold(&mut qyr[lo..hi]);
    }
}

/// Cells `lo..hi` of one row, whose first cell has the flat index `row0`: what a row pass
/// works on (the row's slices are indexed by `i`, the grid's arrays by `row0 + i`).
#[derive(Clone, Copy, Debug)]
pub(super) struct RowSpan {
    pub(super) row0: usize,
    pub(super) lo: usize,
    pub(super) hi: usize,
}

/// One row's depth and its momentum, which a friction pass updates in place.
pub(super) struct RowMomentum<'r> {
    pub(super) h: &'r [f64],
    pub(super) qx: &'r mut [f64],
    pub(super) qy: &'r mut [f64],
}

impl RowSpan {
    pub(super) fn new(row0: usize, lo: usize, hi: usize) -> Self {
        Self { row0, lo, hi }
    }
}

impl<'r> RowMomentum<'r> {
    pub(super) fn new(h: &'r [f64], qx: &'r mut [f64], qy: &'r mut [f64]) -> Self {
        Self { h, qx, qy }
    }
}

/// Backward-Euler friction on the momentum magnitude of cells `lo..hi` of a row, direction
/// kept. Friction per unit horizontal area on the horizontal momentum is g H cosθ μ_b · v/|u_s|;
/// with `numerics.curvature`, g cosθ is the normal acceleration g_n of `curvature.rs` (chosen
/// once per row, so that a scene without it runs the loop it always ran).
#[inline]
pub(super) fn friction_row(cx: &RowCtx, dt: f64, span: RowSpan, q: &mut RowMomentum) {
    // The law chosen once per row, not per cell: each law's loop then computes only what that
    // law reads of the basal state (Voellmy and Coulomb read no speed, no c1).
    match cx.law {
        Friction::Coulomb { mu } => {
            let law = Coulomb { mu: *mu };
            friction_law_row(cx, &law, dt, span, q)
        }
        Friction::Voellmy { mu, xi } => {
            let law = Voellmy { mu: *mu, xi: *xi };
            friction_law_row(cx, &law, dt, span, q)
        }
        Friction::Granular(g) => friction_law_row(cx, &g.law, dt, span, q),
        Friction::Samosat(s) => {
            let law = s.law();
            friction_law_row(cx, &law, dt, span, q)
        }
    }
    if let Some(r) = cx.res {
        drag_cells(cx, r, dt, span, q);
    }
}

/// The first stage's friction (SSP-RK2): forward Euler over `dt` at the stage's source `a` on
/// the stage's result b* (cells `lo..hi` of a row): |b| = max(|b*| − dt r(a), 0) in the
/// direction of b*, r(a) the rate at which friction (and the forest's drag) takes horizontal
/// momentum from a, g H cos_n μ_b(a)/rr + c_res rr |q|²/(cosθ H²). With the last update's
/// backward-Euler friction over dt/2 (`Sim::friction_dt`) the step treats friction by the
/// trapezoidal rule and driving by Heun's: second order for any law, and exact for a block at
/// constant deceleration. The clamp keeps what the implicit step keeps: friction stops a flow
/// (a cell at rest under its yield stays at rest) and never reverses it. At a cell dry in `a`
/// the rate is b*'s own.
pub(super) fn explicit_friction_row(
    cx: &RowCtx,
    dt: f64,
    span: RowSpan,
    a: &Fields,
    q: &mut RowMomentum,
) {
    match cx.law {
        Friction::Coulomb { mu } => {
            let law = Coulomb { mu: *mu };
            explicit_cells(cx, &law, dt, span, a, q)
        }
        Friction::Voellmy { mu, xi } => {
            let law = Voellmy { mu: *mu, xi: *xi };
            explicit_cells(cx, &law, dt, span, a, q)
        }
        Friction::Granular(g) => explicit_cells(cx, &g.law, dt, span, a, q),
        Friction::Samosat(s) => {
            let law = s.law();
            explicit_cells(cx, &law, dt, span, a, q)
        }
    }
}

#[inline(always)]
fn explicit_cells<L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    dt: f64,
    span: RowSpan,
    a: &Fields,
    q: &mut RowMomentum,
) {
    let RowSpan { row0, lo, hi } = span;
    let (hr, qxr, qyr) = (q.h, &mut *q.qx, &mut *q.qy);
    let m = cx.m;
    // SAFETY: only the task of this row calls this for the row (rows.rs contract).
    let mut memo = cx
        .memo
        .as_ref()
        .map(|mc| unsafe { (mc.c1.slice(row0, m.nx), mc.ks.slice(row0, m.nx), mc.law) });
    let forest = cx.res.as_ref().map(|r| unsafe { r.c.slice(row0, m.nx) });
    let mut i = lo;
    if cx.curv.is_none() {
        while i + 4 <= hi {
            explicit_four(
                cx,
                law,
                memo.as_mut(),
                forest.as_deref(),
                dt,
                row0,
                i,
                a,
                hr,
                qxr,
                qyr,
            );
            i += 4;
        }
    }
    for i in i..hi {
        let c = row0 + i;
        if hr[i] <= 0.0 {
            qxr[i] = 0.0;
            qyr[i] = 0.0;
            continue;
        }
        let (qx, qy) = (qxr[i], qyr[i]);
        let ms = (qx * qx + qy * qy).sqrt();
        if ms == 0.0 {
            continue;
        }
        // The state the rate is taken at: a, or b* where a is dry.
        let (h, sx, sy) = if a.h[c] > 0.0 {
            (a.h[c], a.qx[c], a.qy[c])
        } else {
            (hr[i], qx, qy)
        };
        let msa = (sx * sx + sy * sy).sqrt();
        // At rest in a the yield acts against b*'s direction.
        let rr = if msa > 0.0 {
            m.speed_ratio(c, sx, sy)
        } else {
            m.speed_ratio(c, qx, qy)
        };
        let cos = m.cos[c];
        let cos_n = match cx.curv {
            Some(k) => k.normal_cos(c, sx, sy, h, cos),
            None => cos,
        };
        let c1 = cx.n.map_or(0.0, |n| c1_of_nu(n[c] / h, cx.cs0, cx.d_ratio));
        let bare = BasalState {
            h: h * cos,
            speed: msa * rr / h,
            cos_theta: cos_n,
            tan_theta: m.tan[c],
            c1,
            k_sum: None,
        };
        let k_sum = memo
            .as_mut()
            .map(|(mc1, mks, g)| super::snow::k_sum_for(g, &bare, &mut mc1[i], &mut mks[i]));
        let state = BasalState { k_sum, ..bare };
        let mut rate = G * h * cos_n / rr * law.mu(&state);
        if let Some(cr) = &forest {
            rate += cr[i] * rr * msa * msa / (cos * h * h);
        }
        let f = max(ms - dt * rate, 0.0) / ms;
        qxr[i] = qx * f;
        qyr[i] = qy * f;
    }
}

/// `explicit_cells`' loop on cells `i..i + 4` of a row, without curvature: its operations in
/// its order in every lane, its branches as selects, the law's `mu4`, and the snowball fraction
/// and ΣK memo one lane at a time for the lanes that reach them in the one-cell loop, so that
/// every lane has the one-cell loop's bits (test
/// `four_lane_explicit_friction_is_the_one_cell_friction_bit_for_bit`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn explicit_four<L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    memo: Option<&mut (&mut [f64], &mut [f64], &GranularLaw)>,
    forest: Option<&[f64]>,
    dt: f64,
    row0: usize,
    i: usize,
    a: &Fields,
    hr: &[f64],
    qxr: &mut [f64],
    qyr: &mut [f64],
) {
    let m = cx.m;
    let c = row0 + i;
    let (zero, one) = (f64x4::splat(0.0), f64x4::splat(1.0));
    let (hb, qx, qy) = (four(hr, i), four(qxr, i), four(qyr, i));
    let ms = (qx * qx + qy * qy).sqrt();
    let (dry, rest) = (hb.simd_le(zero), ms.simd_eq(zero));
    if (dry | rest).all() {
        // No lane moves (a deposit, the region's dry margin): what the selects below give.
        put(qxr, i, dry.select(zero, qx));
        put(qyr, i, dry.select(zero, qy));
        return;
    }
    let ha = four(&a.h, c);
    let wet_a = ha.simd_gt(zero);
    let h = wet_a.select(ha, hb);
    let sx = wet_a.select(four(&a.qx, c), qx);
    let sy = wet_a.select(four(&a.qy, c), qy);
    let msa = (sx * sx + sy * sy).sqrt();
    let moving_a = msa.simd_gt(zero);
    let (dx, dy) = (moving_a.select(sx, qx), moving_a.select(sy, qy));
    let v2 = dx * dx + dy * dy;
    let vz = dx * four(&m.zx, c) + dy * four(&m.zy, c);
    let rr = v2.simd_eq(zero).select(one, (one + vz * vz / v2).sqrt());
    let cos = four(&m.cos, c);
    let (hn, speed, tan) = (h * cos, msa * rr / h, four(&m.tan, c));
    let (c1, k_sum) = match cx.n {
        Some(n) => {
            let lanes = (hn, speed, cos, tan);
            snow_lanes(cx, n, memo, c, i, (dry | rest).to_bitmask(), h, lanes)
        }
        None => (zero, None),
    };
    let state = BasalLanes {
        h: hn,
        speed,
        cos_theta: cos,
        tan_theta: tan,
        c1,
        k_sum,
    };
    let g = f64x4::splat(G);
    let mut rate = g * h * cos / rr * law.mu4(&state);
    if let Some(cr) = forest {
        rate += four(cr, i) * rr * msa * msa / (cos * h * h);
    }
    let f = max4(ms - f64x4::splat(dt) * rate, zero) / ms;
    put(qxr, i, dry.select(zero, rest.select(qx, qx * f)));
    put(qyr, i, dry.select(zero, rest.select(qy, qy * f)));
}

/// The forest's drag after the basal friction, backward Euler like it (operator splitting
/// within the one implicit step): τ_res = ρ c_res |u|² per unit bed area becomes, on the
/// horizontal momentum m = |q|, dm/dt = −c_res rr m²/(cosθ H²) (rr = |u|/|v|, the same
/// projection as the friction's), solved by `physics::resistance::drag_momentum`: direction
/// kept, magnitude in [0, m*]. A cell whose depth or speed passes the destruction limits loses
/// its forest for good (its coefficient set to 0) and feels no drag from then on.
#[inline(never)]
fn drag_cells(cx: &RowCtx, r: ResCtx, dt: f64, span: RowSpan, q: &mut RowMomentum) {
    let RowSpan { row0, lo, hi } = span;
    let (hr, qxr, qyr) = (q.h, &mut *q.qx, &mut *q.qy);
    let m = cx.m;
    // SAFETY: only the task of this row calls this for the row (rows.rs contract).
    let cr = unsafe { r.c.slice(row0, m.nx) };
    for i in lo..hi {
        let cres = cr[i];
        let h = hr[i];
        if cres == 0.0 || h <= 0.0 {
            continue;
        }
        let c = row0 + i;
        let (qx, qy) = (qxr[i], qyr[i]);
        let ms = (qx * qx + qy * qy).sqrt();
        if ms == 0.0 {
            continue;
        }
        let rr = m.speed_ratio(c, qx, qy);
        let cos = m.cos[c];
        if h * cos > r.depth_m || ms * rr / h > r.speed_m_s {
            cr[i] = 0.0;
            continue;
        }
        let mm = drag_momentum(ms, dt * cres * rr / (cos * h * h));
        let f = mm / ms;
        qxr[i] = qx * f;
        qyr[i] = qy * f;
    }
}

/// `friction_row` with the law `law`, with or without the bed's curvature.
#[inline(always)]
fn friction_law_row<L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    dt: f64,
    span: RowSpan,
    q: &mut RowMomentum,
) {
    if cx.curv.is_some() {
        friction_cells::<true, L>(cx, law, dt, span, q)
    } else {
        friction_cells::<false, L>(cx, law, dt, span, q)
    }
}

/// `friction_row`'s loop; `CURV` (with `cx.curv` given) adds the centrifugal term. Without it
/// and without snowballs (the basal state then comes from the cell's own arrays alone), four
/// cells at a time (`friction_four`), the rest one by one (`friction_cell`): the same bits.
#[inline(always)]
fn friction_cells<const CURV: bool, L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    dt: f64,
    span: RowSpan,
    q: &mut RowMomentum,
) {
    let RowSpan { row0, lo, hi } = span;
    let (hr, qxr, qyr) = (q.h, &mut *q.qx, &mut *q.qy);
    let m = cx.m;
    // SAFETY: only the task of this row calls this for the row (rows.rs contract).
    let mut memo = cx
        .memo
        .as_ref()
        .map(|mc| unsafe { (mc.c1.slice(row0, m.nx), mc.ks.slice(row0, m.nx), mc.law) });
    let mut i = lo;
    if !CURV {
        // With snowballs or without, chosen once per row: without, the loop reads no ν.
        if cx.n.is_some() {
            while i + 4 <= hi {
                friction_four::<true, L>(cx, law, memo.as_mut(), dt, row0, i, hr, qxr, qyr);
                i += 4;
            }
        } else {
            while i + 4 <= hi {
                friction_four::<false, L>(cx, law, None, dt, row0, i, hr, qxr, qyr);
                i += 4;
            }
        }
    }
    for i in i..hi {
        let c = row0 + i;
        let h = hr[i];
        if h <= 0.0 {
            // Round-off negatives cannot occur under the CFL limit; a true zero has no momentum.
            qxr[i] = 0.0;
            qyr[i] = 0.0;
            continue;
        }
        let (qx, qy) = (qxr[i], qyr[i]);
        let ms = (qx * qx + qy * qy).sqrt();
        if ms == 0.0 {
            continue;
        }
        let rr = m.speed_ratio(c, qx, qy);
        let cos = m.cos[c];
        // g_n / g: the normal stress's cos θ, or with curvature cosθ (1 + vᵀ∇∇z v / g), floored.
        let cos_n = match cx.curv {
            Some(k) if CURV => k.normal_cos(c, qx, qy, h, cos),
            _ => cos,
        };
        let c1 = cx.n.map_or(0.0, |n| c1_of_nu(n[c] / h, cx.cs0, cx.d_ratio));
        let bare = BasalState {
            h: h * cos,
            speed: ms * rr / h,
            cos_theta: cos_n,
            tan_theta: m.tan[c],
            c1,
            k_sum: None,
        };
        let k_sum = memo
            .as_mut()
            .map(|(mc1, mks, g)| super::snow::k_sum_for(g, &bare, &mut mc1[i], &mut mks[i]));
        let state = BasalState { k_sum, ..bare };
        let mm = law.implicit_momentum(ms, dt * G * h * cos_n / rr, rr / h, &state);
        let f = mm / ms;
        qxr[i] = qx * f;
        qyr[i] = qy * f;
    }
}

/// The loop of `friction_cells` on cells `i..i + 4` of a row, without curvature: its
/// operations in its order in every lane (`Metric::speed_ratio` included), its two early exits
/// (a dry cell loses its momentum, a cell at rest keeps it) as selects, and the law's
/// `implicit_momentum4`; the snowball fraction and the ΣK memo, where the cells carry
/// snowballs, one lane at a time for the lanes that reach them in the one-cell loop. So every
/// lane has the bits of the one-cell loop (test
/// `four_lane_friction_is_the_one_cell_friction_bit_for_bit`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn friction_four<const SNOW: bool, L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    memo: Option<&mut (&mut [f64], &mut [f64], &GranularLaw)>,
    dt: f64,
    row0: usize,
    i: usize,
    hr: &[f64],
    qxr: &mut [f64],
    qyr: &mut [f64],
) {
    let m = cx.m;
    let c = row0 + i;
    let (zero, one) = (f64x4::splat(0.0), f64x4::splat(1.0));
    let (h, qx, qy) = (four(hr, i), four(qxr, i), four(qyr, i));
    let (cos, tan) = (four(&m.cos, c), four(&m.tan, c));
    let (zx, zy) = (four(&m.zx, c), four(&m.zy, c));
    let v2 = qx * qx + qy * qy;
    let ms = v2.sqrt();
    let (dry, rest) = (h.simd_le(zero), ms.simd_eq(zero));
    if (dry | rest).all() {
        // No lane moves (a deposit, the region's dry margin): what the selects below give.
        put(qxr, i, dry.select(zero, qx));
        put(qyr, i, dry.select(zero, qy));
        return;
    }
    let vz = qx * zx + qy * zy;
    let rr = (one + vz * vz / v2).sqrt();
    let (hn, speed) = (h * cos, ms * rr / h);
    let (c1, k_sum) = match (SNOW, cx.n) {
        // The lanes the one-cell loop takes past its early exits (wet, moving).
        (true, Some(n)) => {
            let still = (dry | rest).to_bitmask();
            snow_lanes(cx, n, memo, c, i, still, h, (hn, speed, cos, tan))
        }
        _ => (zero, None),
    };
    let state = BasalLanes {
        h: hn,
        speed,
        cos_theta: cos,
        tan_theta: tan,
        c1,
        k_sum,
    };
    let a = f64x4::splat(dt) * f64x4::splat(G) * h * cos / rr;
    let mm = law.implicit_momentum4(ms, a, rr / h, &state);
    let f = mm / ms;
    put(qxr, i, dry.select(zero, rest.select(qx, qx * f)));
    put(qyr, i, dry.select(zero, rest.select(qy, qy * f)));
}

/// The snowball fraction c1 of four cells from H·ν (`n`) and depth `h`, and their ΣK from the
/// memo where there is one (`snow::k_sum_for` on each lane's basal state, from `lanes`: the
/// slope-normal depth, speed, cos θ and tan θ), one lane at a time for the lanes not in `skip`
/// (those the one-cell loops take past their early exits); 0 and ΣK 1 in the others, which
/// the caller selects away. Out of line: it runs only with snowballs, and inlined into the
/// cell update's loop (which inlines every law's friction) it slowed that loop for all laws.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn snow_lanes(
    cx: &RowCtx,
    n: &[f64],
    mut memo: Option<&mut (&mut [f64], &mut [f64], &GranularLaw)>,
    c: usize,
    i: usize,
    skip: u32,
    h: f64x4,
    lanes: (f64x4, f64x4, f64x4, f64x4),
) -> (f64x4, Option<f64x4>) {
    let hs = h.as_array();
    let mut c1s = [0.0; 4];
    let mut ks = [1.0; 4];
    for l in (0..4).filter(|l| skip & (1 << l) == 0) {
        c1s[l] = c1_of_nu(n[c + l] / hs[l], cx.cs0, cx.d_ratio);
        if let Some((mc1, mks, g)) = memo.as_deref_mut() {
            let lane = BasalState {
                h: lanes.0.as_array()[l],
                speed: lanes.1.as_array()[l],
                cos_theta: lanes.2.as_array()[l],
                tan_theta: lanes.3.as_array()[l],
                c1: c1s[l],
                k_sum: None,
            };
            ks[l] = super::snow::k_sum_for(g, &lane, &mut mc1[i + l], &mut mks[i + l]);
        }
    }
    let k_sum = memo.is_some().then(|| f64x4::from_array(ks));
    (f64x4::from_array(c1s), k_sum)
}

/// Slope-parallel speeds of a row segment into `sp` (arguments are the segment's slices; as a
/// function of its own so that the slices are known not to alias and the loop vectorises).
#[inline(never)]
fn speeds_row(
    h: &[f64],
    qx: &[f64],
    qy: &[f64],
    thr: &[f64],
    zx: &[f64],
    zy: &[f64],
    sp: &mut [f64],
) {
    let n = sp.len();
    let (h, qx, qy, thr, zx, zy) = (&h[..n], &qx[..n], &qy[..n], &thr[..n], &zx[..n], &zy[..n]);
    for k in 0..n {
        let (h, qx, qy) = (h[k], qx[k], qy[k]);
        let v2 = qx * qx + qy * qy;
        let flows = (h > 0.0) & (h >= thr[k]) & (v2 > 0.0);
        let v2s = if v2 > 0.0 { v2 } else { 1.0 };
        let vz = qx * zx[k] + qy * zy[k];
        let rr = (1.0 + vz * vz / v2s).sqrt();
        let hs = if flows { h } else { 1.0 };
        let speed = v2.sqrt() * rr / hs;
        sp[k] = if flows { speed } else { 0.0 };
    }
}

/// Grows an inclusive column extent by column i, the row's columns visited in increasing
/// order (as `stats_row` does): i is then the extent's last column.
#[inline(always)]
fn extend(e: &mut Option<(usize, usize)>, i: usize) {
    debug_assert!(
        e.is_none_or(|(_, hi)| hi <= i),
        "columns in increasing order"
    );
    *e = Some((e.map_or(i, |(lo, _)| lo), i));
}

/// What a wet cell outside the region adds to its row's statistics: it is at rest with a depth
/// below the flow threshold (`region.rs`), so its volume, its depth and, where its depth passes
/// the front threshold, its place along the thalweg; speed, energy and peaks are unchanged.
#[inline(always)]
fn resting_cell(cx: &RowCtx, s: &mut Stats, c: usize, i: usize, h: f64) {
    if h <= 0.0 {
        return;
    }
    extend(&mut s.wet, i);
    // Only a refreshed metric (`numerics.live_metric`) can lower a cell's flow threshold
    // below its depth while it rests outside the region: it is live again from the next step.
    if h >= cx.thr[c] {
        extend(&mut s.live, i);
    }
    let depth = h * cx.m.cos[c];
    s.volume += h * cx.area;
    s.at_rest_volume += h * cx.area;
    s.max_depth = max(s.max_depth, depth);
    if depth > cx.front_h
        && let Some(ts) = cx.thal
    {
        let sv = ts[c];
        if sv.is_finite() && (s.front.is_nan() || sv > s.front) {
            s.front = sv;
        }
    }
}

/// A row's peaks and arrival times, which `stats_row` raises.
struct Peaks<'a> {
    pd: &'a mut [f64],
    ps: &'a mut [f64],
    pp: &'a mut [f64],
    ar: &'a mut [f64],
}

/// What cell i of a row (column i, grid cell `row0 + i`; state h, qx, qy, slope-parallel speed
/// `speed`) adds to the row's statistics, peaks and arrival.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn stat_cell(
    cx: &RowCtx,
    s: &mut Stats,
    o: &mut Peaks,
    row0: usize,
    i: usize,
    h: f64,
    qx: f64,
    qy: f64,
    speed: f64,
) {
    let c = row0 + i;
    if !(h.is_finite() && qx.is_finite() && qy.is_finite()) {
        s.bad.get_or_insert((c, Bad::NonFinite));
        return;
    }
    if h <= 0.0 {
        if h < 0.0 {
            s.bad.get_or_insert((c, Bad::Negative(h)));
        }
        return;
    }
    extend(&mut s.wet, i);
    let moving = qx != 0.0 || qy != 0.0;
    if moving || h >= cx.thr[c] {
        extend(&mut s.live, i);
    }
    let depth = h * cx.m.cos[c];
    s.volume += h * cx.area;
    let resting = cx.steps > 0 && !moving;
    if resting {
        s.at_rest_volume += h * cx.area;
    }
    if speed > cx.stop_speed {
        s.moving_volume += h * cx.area;
    }
    s.ke += 0.5 * h * cx.area * speed * speed;
    s.max_speed = max(s.max_speed, speed);
    s.max_depth = max(s.max_depth, depth);
    if s.bad.is_none() && speed > cx.max_speed {
        s.bad = Some((c, Bad::TooFast(speed)));
    }
    o.pd[i] = max(o.pd[i], depth);
    o.ps[i] = max(o.ps[i], speed);
    o.pp[i] = max(o.pp[i], cx.rho * speed * speed * 1e-3);
    if depth > cx.front_h {
        if o.ar[i].is_nan() {
            o.ar[i] = cx.t;
        }
        front_cell(cx, s, c);
    }
}

/// The thalweg position of cell c, where there is a thalweg, advances the row's front.
#[inline(always)]
fn front_cell(cx: &RowCtx, s: &mut Stats, c: usize) {
    if let Some(ts) = cx.thal {
        let sv = ts[c];
        if sv.is_finite() && (s.front.is_nan() || sv > s.front) {
            s.front = sv;
        }
    }
}

/// `stat_cell` on cells `i..i + 4` of a row at once where all four are finite, none is too
/// fast and none negative (returns false, having changed nothing, where one is not: the caller then takes them
/// one by one, which finds the first bad cell). Every lane computes what `stat_cell` computes
/// for its cell and selects by its branches; the sums and maxima then take the four lanes in
/// column order, a dry lane adding +0 (which leaves every sum, never -0, as it was) and raising
/// no maximum; the extents take the first and the last wet (live) lane, and the front the
/// lanes past the front depth in order: the bits of four `stat_cell` calls (test
/// `four_lane_statistics_are_the_one_cell_statistics_bit_for_bit`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn stats_four(
    cx: &RowCtx,
    s: &mut Stats,
    o: &mut Peaks,
    row0: usize,
    i: usize,
    hr: &[f64],
    qxr: &[f64],
    qyr: &[f64],
    sp: &[f64],
) -> bool {
    let c = row0 + i;
    let zero = f64x4::splat(0.0);
    let (h, qx, qy, speed) = (four(hr, i), four(qxr, i), four(qyr, i), four(sp, i));
    // x · 0 is ±0 where x is finite, NaN where it is infinite or NaN.
    let finite = (h * zero + qx * zero + qy * zero).simd_eq(zero);
    let wet = h.simd_gt(zero);
    let too_fast = wet & speed.simd_gt(f64x4::splat(cx.max_speed));
    if finite.to_bitmask() != 0b1111 || too_fast.any() || h.simd_lt(zero).any() {
        return false;
    }
    let bits = wet.to_bitmask();
    if bits == 0 {
        return true;
    }
    let moving = qx.simd_ne(zero) | qy.simd_ne(zero);
    let live = wet & (moving | h.simd_ge(four(cx.thr, c)));
    let depth = h * four(&cx.m.cos, c);
    let area = f64x4::splat(cx.area);
    let vol = h * area;
    let keep = |m: f64x4, x: f64x4| m.select(x, zero).to_array();
    let rest = if cx.steps > 0 { wet & !moving } else { zero };
    let ke = f64x4::splat(0.5) * h * area * speed * speed;
    let fast = wet & speed.simd_gt(f64x4::splat(cx.stop_speed));
    let (vol, rest_vol, ke) = (keep(wet, vol), keep(rest, vol), keep(wet, ke));
    let moving_vol = keep(fast, h * area);
    let (sp4, dp4) = (keep(wet, speed), keep(wet, depth));
    for l in 0..4 {
        s.volume += vol[l];
        s.at_rest_volume += rest_vol[l];
        s.moving_volume += moving_vol[l];
        s.ke += ke[l];
        s.max_speed = max(s.max_speed, sp4[l]);
        s.max_depth = max(s.max_depth, dp4[l]);
    }
    extend(&mut s.wet, i + bits.trailing_zeros() as usize);
    extend(&mut s.wet, i + 31 - bits.leading_zeros() as usize);
    let lb = live.to_bitmask();
    if lb != 0 {
        extend(&mut s.live, i + lb.trailing_zeros() as usize);
        extend(&mut s.live, i + 31 - lb.leading_zeros() as usize);
    }
    // A dry lane raises its peak by −∞, which leaves any value as it is (`max` keeps its first
    // argument unless the second is larger): the peaks are stored whole, not through a mask
    // (a masked store is slow on some x86-64 cores).
    let raise = |s: &mut [f64], y: f64x4| {
        let y = wet.select(y, f64x4::splat(f64::NEG_INFINITY));
        put(s, i, lanes::max(four(s, i), y));
    };
    raise(o.pd, depth);
    raise(o.ps, speed);
    raise(
        o.pp,
        f64x4::splat(cx.rho) * speed * speed * f64x4::splat(1e-3),
    );
    let front = wet & depth.simd_gt(f64x4::splat(cx.front_h));
    let fb = front.to_bitmask();
    if fb != 0 {
        let ar = four(o.ar, i);
        let arrives = front & ar.is_nan();
        if arrives.any() {
            put(o.ar, i, arrives.select(f64x4::splat(cx.t), ar));
        }
        for l in 0..4 {
            if fb >> l & 1 != 0 {
                front_cell(cx, s, c + l);
            }
        }
    }
    true
}

/// Peaks, arrival, finiteness and divergence checks of cells `lo..hi` of row j, and the
/// resting wet cells of `wet` (the row's wet extent) outside them, in column order.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
#[inline]
pub(super) fn stats_row(
    cx: &RowCtx,
    o: &StatPtrs,
    j: usize,
    lo: usize,
    hi: usize,
    wet: (usize, usize),
    hr: &[f64],
    qxr: &[f64],
    qyr: &[f64],
) {
    let m = cx.m;
    let nx = m.nx;
    let row0 = j * nx;
    // SAFETY: only the task of row j calls this for row j (rows.rs contract).
    let (pd, ps, pp, ar, sp, out) = unsafe {
        (
            o.pd.slice(row0, nx),
            o.ps.slice(row0, nx),
            o.pp.slice(row0, nx),
            o.ar.slice(row0, nx),
            o.sp.slice(row0, nx),
            &mut o.rows.slice(j, 1)[0],
        )
    };
    let mut s = Stats::empty();
    let (wlo, whi) = wet;
    if lo >= hi {
        for i in wlo..whi {
            resting_cell(cx, &mut s, row0 + i, i, hr[i]);
        }
        *out = s;
        return;
    }
    for i in wlo..whi.min(lo) {
        resting_cell(cx, &mut s, row0 + i, i, hr[i]);
    }
    // Speeds first, branch-free over contiguous slices so that the square roots and divisions
    // vectorise: the same arithmetic as `v2.sqrt() * m.speed_ratio(c, qx, qy) / h` where the
    // cell flows (h ≥ threshold, q ≠ 0), else 0 (dry cells included: their threshold is > 0).
    // A non-finite cell ends the run with an error, so what it writes here is never seen.
    speeds_row(
        &hr[lo..hi],
        &qxr[lo..hi],
        &qyr[lo..hi],
        &cx.thr[row0 + lo..row0 + hi],
        &m.zx[row0 + lo..row0 + hi],
        &m.zy[row0 + lo..row0 + hi],
        &mut sp[lo..hi],
    );
    let mut peaks = Peaks { pd, ps, pp, ar };
    let mut i = lo;
    while i + 4 <= hi {
        if !stats_four(cx, &mut s, &mut peaks, row0, i, hr, qxr, qyr, sp) {
            for k in i..i + 4 {
                stat_cell(
                    cx, &mut s, &mut peaks, row0, k, hr[k], qxr[k], qyr[k], sp[k],
                );
            }
        }
        i += 4;
    }
    for k in i..hi {
        stat_cell(
            cx, &mut s, &mut peaks, row0, k, hr[k], qxr[k], qyr[k], sp[k],
        );
    }
    for i in wlo.max(hi)..whi {
        resting_cell(cx, &mut s, row0 + i, i, hr[i]);
    }
    *out = s;
}

#[allow(clippy::too_many_arguments)]
pub(super) fn row_ctx<'b>(
    m: &'b Metric,
    sc: &'b Scene,
    thr: &'b [f64],
    t: f64,
    steps: usize,
    n: Option<&'b [f64]>,
    curv: Option<&'b Curvature>,
    res: Option<ResCtx>,
    memo: Option<MemoCtx<'b>>,
) -> RowCtx<'b> {
    let (cs0, d_ratio) = match &sc.friction {
        Friction::Granular(g) => (g.law.cs0(), g.law.d_ratio()),
        _ => (0.0, 0.0),
    };
    RowCtx {
        n,
        curv,
        res,
        memo,
        cs0,
        d_ratio,
        m,
        law: &sc.friction,
        thr,
        thal: sc.thalweg_s.as_deref(),
        area: m.dx * m.dx,
        rho: sc.density_kg_m3,
        front_h: sc.front_depth_m,
        max_speed: sc.numerics.max_speed_m_s,
        stop_speed: sc.stop_speed_m_s(),
        t,
        steps,
    }
}

impl Sim<'_> {
    /// Raw row access to the forest's coefficients, with `[[resistance]]`.
    pub(super) fn res_ctx(&mut self) -> Option<ResCtx> {
        let r = self.sc.resistance.as_ref()?;
        Some(ResCtx {
            c: Sp::new(self.res.as_mut()?),
            depth_m: r.destroy_depth_m,
            speed_m_s: r.destroy_speed_m_s,
        })
    }

    /// Raw row access to the arrays the statistics pass writes.
    pub(super) fn stat_ptrs(&mut self) -> StatPtrs {
        StatPtrs {
            pd: Sp::new(&mut self.peak_depth),
            ps: Sp::new(&mut self.peak_speed),
            pp: Sp::new(&mut self.peak_p),
            ar: Sp::new(&mut self.arrival),
            sp: Sp::new(&mut self.speed),
            rows: Sp::new(&mut self.srow),
        }
    }

    /// Friction (when `dt` is given) and statistics of `a` over the region, as a separate pass.
    pub(super) fn finish_pass(&mut self, dt: Option<f64>, t: f64, steps: usize) {
        self.finish_pass_with(dt, true, false, t, steps)
    }

    /// Friction (when `dt` is given) and, when `stats`, the statistics, as a separate pass.
    ///
    /// With `sync` (the last pass of a first-order step), each row of the region of `a` is then
    /// copied into the stage buffer `b`, while it is in cache. After the step's swap `b` holds
    /// the state of the step before over the region; the copy keeps `b == a` outside every later
    /// region, so the next swap brings back no older values (a cell that left the region keeps
    /// its state: the wet, resting cells of `region.rs`).
    pub(super) fn finish_pass_with(
        &mut self,
        dt: Option<f64>,
        stats: bool,
        sync: bool,
        t: f64,
        steps: usize,
    ) {
        let stp = self.stat_ptrs();
        let res = self.res_ctx();
        let nx = self.m.nx;
        let prec = self.opts.precision;
        let memo = match (&self.sc.friction, self.snow.memo_ptrs()) {
            (Friction::Granular(g), Some((c1, ks))) => Some(MemoCtx {
                c1,
                ks,
                law: &g.law,
            }),
            _ => None,
        };
        let n = if self.snow.n_on {
            Some(&self.snow.na[..])
        } else {
            None
        };
        let ctx = row_ctx(
            &self.m,
            self.sc,
            &self.thr,
            t,
            steps,
            n,
            self.curv.as_ref(),
            res,
            memo,
        );
        let reg = &self.reg;
        let (ah, aqx, aqy) = (
            Sp::new(&mut self.a.h),
            Sp::new(&mut self.a.qx),
            Sp::new(&mut self.a.qy),
        );
        let (bh, bqx, bqy) = (
            Sp::new(&mut self.b.h),
            Sp::new(&mut self.b.qx),
            Sp::new(&mut self.b.qy),
        );
        let (na, nb, n_on) = (&self.snow.na, Sp::new(&mut self.snow.nb), self.snow.n_on);
        self.team.rows(reg.sj0, reg.sj1, &reg.cum, reg.cells, |j| {
            let (lo, hi) = (reg.lo[j], reg.hi[j]);
            // SAFETY: row j is this task's (rows.rs contract).
            let (hr, qxr, qyr) = unsafe {
                (
                    ah.slice(j * nx, nx),
                    aqx.slice(j * nx, nx),
                    aqy.slice(j * nx, nx),
                )
            };
            if let Some(dt) = dt {
                friction_row(
                    &ctx,
                    dt,
                    RowSpan::new(j * nx, lo, hi),
                    &mut RowMomentum::new(hr, qxr, qyr),
                );
            }
            // After friction, or after the processes when this is the statistics' own pass.
            hold(prec, lo, hi, hr, qxr, qyr);
            if stats {
                stats_row(
                    &ctx,
                    &stp,
                    j,
                    lo,
                    hi,
                    (reg.wlo[j], reg.whi[j]),
                    hr,
                    qxr,
                    qyr,
                );
            }
            if sync && lo < hi {
                let r = j * nx + lo..j * nx + hi;
                // SAFETY: row j is this task's (rows.rs contract).
                unsafe {
                    bh.slice(j * nx, nx)[lo..hi].copy_from_slice(&hr[lo..hi]);
                    bqx.slice(j * nx, nx)[lo..hi].copy_from_slice(&qxr[lo..hi]);
                    bqy.slice(j * nx, nx)[lo..hi].copy_from_slice(&qyr[lo..hi]);
                    if n_on {
                        nb.slice(j * nx, nx)[lo..hi].copy_from_slice(&na[r]);
                    }
                }
            }
        });
    }

    /// Reduces the row statistics in row order, checks them, and moves the region.
    pub(super) fn reduce_stats(&mut self) -> Result<Stats, SolverError> {
        let tot = self.sum_rows();
        if let Some(bad) = tot.bad {
            return Err(self.bad_cell_error(bad));
        }
        self.next_region();
        Ok(tot)
    }

    /// The sum (volumes, energy) and the max (speed, depth, front) of the row statistics, and
    /// the first bad cell, in row order: the same bits whatever the thread count.
    fn sum_rows(&self) -> Stats {
        let (j0, j1) = (self.reg.sj0, self.reg.sj1);
        let mut tot = Stats::empty();
        for j in j0..j1 {
            let r = &self.srow[j];
            tot.volume += r.volume;
            tot.at_rest_volume += r.at_rest_volume;
            tot.moving_volume += r.moving_volume;
            tot.ke += r.ke;
            tot.max_speed = tot.max_speed.max(r.max_speed);
            tot.max_depth = tot.max_depth.max(r.max_depth);
            if r.front.is_finite() && (tot.front.is_nan() || r.front > tot.front) {
                tot.front = r.front;
            }
            if tot.bad.is_none() {
                tot.bad = r.bad;
            }
            if let Some((lo, hi)) = r.wet {
                tot.wet = Some(match tot.wet {
                    None => (lo, hi),
                    Some((a, b)) => (a.min(lo), b.max(hi)),
                });
            }
        }
        tot
    }

    /// The error that names the first non-finite or too fast cell.
    fn bad_cell_error(&self, (c, bad): (usize, Bad)) -> SolverError {
        let (nx, t) = (self.m.nx, self.t);
        let g = &self.sc.dem.geom;
        let (i, j) = (c % nx, c / nx);
        let (x, y) = g.center(i, j);
        match bad {
            Bad::NonFinite => SolverError::NonFinite {
                i,
                j,
                x,
                y,
                t,
                steps: self.steps,
            },
            Bad::Negative(h) => SolverError::NegativeDepth {
                h,
                i,
                j,
                x,
                y,
                t,
                steps: self.steps,
                cfl: self.sc.numerics.cfl,
            },
            Bad::TooFast(speed) => SolverError::Diverged {
                speed,
                limit: self.sc.numerics.max_speed_m_s,
                i,
                j,
                x,
                y,
                t,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Order;
    use crate::solver::RunOptions;
    use crate::terrain::{GridGeom, Raster};
    use crate::verify::scene_on;

    /// A negative depth is an error of the run naming the cell and the time, never skipped (nor
    /// is a NaN one): in the statistics of the one-cell loop and of four lanes alike.
    #[test]
    fn a_negative_or_nan_depth_is_an_error_naming_the_cell() {
        let (nx, ny) = (13, 5);
        let dem = Raster::filled(GridGeom::new(nx, ny, 0.0, 0.0, 2.0), 0.0);
        let sc = scene_on(
            dem,
            vec![1.0; nx * ny],
            Friction::Coulomb { mu: 0.3 },
            Order::Second,
            1.0,
        );
        let opts = RunOptions::default();
        for (i, bad) in [(2, -1e-9), (8, -0.5), (11, f64::NAN)] {
            let mut sim = Sim::new(&sc, &opts).unwrap();
            let c = 3 * nx + i;
            sim.a.h[c] = bad;
            sim.finish_pass(None, 1.25, 7);
            let Err(e) = sim.reduce_stats() else {
                panic!("a bad depth {bad} is an error");
            };
            let e = e.to_string();
            let want = if bad.is_nan() {
                "non-finite"
            } else {
                "negative depth"
            };
            assert!(e.contains(want), "{e}");
            assert!(e.contains(&format!("column {i}, row 3")), "{e}");
            assert!(e.contains("t = "), "{e}");
        }
    }

    /// Rows of a rough bed (every cell its own slope and direction), each with dry cells, cells
    /// at rest, ones the friction stops, slow and fast ones, under each law (the granular law in
    /// both forms, its plug and shear regimes), without snowballs and with them (fresh snow and
    /// snowball fractions up to c̃_s0, the ΣK memo empty and then filled): the friction of whole
    /// rows, four cells at a time where four remain, gives each cell the bits of the same
    /// friction on that cell alone (the one-cell loop); so does the first stage's explicit
    /// friction (`explicit_friction_row`) from a source state with dry, resting and moving cells.
    #[test]
    fn four_lane_friction_is_the_one_cell_friction_bit_for_bit() {
        use crate::physics::granular::{GranularParams, ResistanceForm};
        use rand::rngs::StdRng;
        use rand::{Rng, SeedableRng};
        let mut rng = StdRng::seed_from_u64(0x9e37_79b9_7f4a_7c15);
        let (nx, ny) = (27, 6);
        let geom = GridGeom::new(nx, ny, 0.0, 0.0, 5.0);
        // The bed's slope changes from column to column, from flat through the granular paper
        // form's hand-over band (tanθ from a ≈ 0.029 to 0.037 with its default constants: both
        // of its terms weighted) to steep (Eq. 11's K > 0 from tanθ > α tanφ_s on), and 5 mm
        // of noise turns each cell its own way.
        let slopes = [0.0, 0.02, 0.03, 0.033, 0.036, 0.05, 0.3, 0.8, 1.5, 1.5];
        let mut z = 0.0;
        let profile: Vec<f64> = (0..nx)
            .map(|i| {
                z -= slopes[i % slopes.len()] * 5.0;
                z
            })
            .collect();
        let dem = Raster {
            geom,
            data: (0..nx * ny)
                .map(|c| profile[c % nx] + 0.005 * rng.random::<f64>())
                .collect(),
        };
        let granular = |form, paper_yield| {
            Friction::Granular(Box::new(
                GranularParams {
                    form,
                    paper_yield,
                    ..Default::default()
                }
                .into(),
            ))
        };
        let laws = [
            Friction::Coulomb { mu: 0.3 },
            Friction::Voellmy {
                mu: 0.155,
                xi: 1000.0,
            },
            granular(ResistanceForm::Regularised, false),
            granular(ResistanceForm::Paper, false),
            granular(ResistanceForm::Paper, true),
        ];
        // (law, with snowballs): without them every law; with them Voellmy (c1 read and
        // ignored, no memo) and both granular forms (with the memo).
        let cases = laws
            .iter()
            .map(|l| (l.clone(), false))
            .chain(laws.iter().skip(1).map(|l| (l.clone(), true)));
        for (law, snowballs) in cases {
            let sc = scene_on(dem.clone(), vec![0.0; nx * ny], law, Order::First, 1.0);
            let opts = RunOptions::default();
            let sim = Sim::new(&sc, &opts).unwrap();
            // H·ν per cell for the rows' depths below; the memo's slots start empty (c1 = 0).
            let mut n = vec![0.0; nx * ny];
            let (mut memo_c1, mut memo_ks) = (vec![0.0; nx * ny], vec![0.0; nx * ny]);
            let granular = match &sc.friction {
                Friction::Granular(g) => Some(&g.law),
                _ => None,
            };
            let mut rows = Vec::new();
            for j in 0..ny {
                let hr: Vec<f64> = (0..nx)
                    .map(|_| match rng.random_range(0..8) {
                        0 => 0.0,
                        1 => 1e-4 * rng.random::<f64>(),
                        _ => 3.0 * rng.random::<f64>(),
                    })
                    .collect();
                let mut q = || match rng.random_range(0..6) {
                    0 => 0.0,
                    1 => 0.01 * (rng.random::<f64>() - 0.5),
                    _ => 60.0 * (rng.random::<f64>() - 0.5),
                };
                let qx0: Vec<f64> = (0..nx).map(|_| q()).collect();
                let qy0: Vec<f64> = (0..nx).map(|_| q()).collect();
                for i in 0..nx {
                    let nu = match rng.random_range(0..4) {
                        0 => 1.0,
                        1 => 0.0,
                        _ => rng.random::<f64>(),
                    };
                    n[j * nx + i] = nu * hr[i];
                }
                rows.push((hr, qx0, qy0));
            }
            // The source state of the explicit friction: dry, resting and moving cells.
            let mut a = Fields::zeros(nx * ny);
            for c in 0..nx * ny {
                a.h[c] = match rng.random_range(0..5) {
                    0 => 0.0,
                    _ => 3.0 * rng.random::<f64>(),
                };
                if a.h[c] > 0.0 && rng.random_range(0..4) > 0 {
                    a.qx[c] = 60.0 * (rng.random::<f64>() - 0.5);
                    a.qy[c] = 60.0 * (rng.random::<f64>() - 0.5);
                }
            }
            // Twice: the memo's slots empty, then holding each cell's ΣK.
            for pass in 0..2 {
                let memo = granular.filter(|_| snowballs).map(|law| MemoCtx {
                    c1: Sp::new(&mut memo_c1),
                    ks: Sp::new(&mut memo_ks),
                    law,
                });
                let nu = snowballs.then_some(&n[..]);
                let ctx = row_ctx(&sim.m, &sc, &sim.thr, 0.0, 0, nu, None, None, memo);
                for (j, (hr, qx0, qy0)) in rows.iter().enumerate() {
                    let (lo, hi) = (j % 3, nx - j % 2);
                    let (mut qx, mut qy) = (qx0.clone(), qy0.clone());
                    friction_row(
                        &ctx,
                        0.05,
                        RowSpan::new(j * nx, lo, hi),
                        &mut RowMomentum::new(hr, &mut qx, &mut qy),
                    );
                    for i in 0..nx {
                        let (mut qxi, mut qyi) = (qx0.clone(), qy0.clone());
                        if (lo..hi).contains(&i) {
                            friction_row(
                                &ctx,
                                0.05,
                                RowSpan::new(j * nx, i, i + 1),
                                &mut RowMomentum::new(hr, &mut qxi, &mut qyi),
                            );
                        }
                        assert_eq!(
                            (qx[i].to_bits(), qy[i].to_bits()),
                            (qxi[i].to_bits(), qyi[i].to_bits()),
                            "{:?}, snowballs {snowballs}, pass {pass}, cell ({i}, {j}): h {}, \
                             H·ν {}, q ({}, {})",
                            sc.friction,
                            hr[i],
                            n[j * nx + i],
                            qx0[i],
                            qy0[i]
                        );
                    }
                    // The first stage's explicit friction, at a source state `a` of its own.
                    let (mut qx, mut qy) = (qx0.clone(), qy0.clone());
                    explicit_friction_row(
                        &ctx,
                        0.05,
                        RowSpan::new(j * nx, lo, hi),
                        &a,
                        &mut RowMomentum::new(hr, &mut qx, &mut qy),
                    );
                    for i in 0..nx {
                        let (mut qxi, mut qyi) = (qx0.clone(), qy0.clone());
                        if (lo..hi).contains(&i) {
                            explicit_friction_row(
                                &ctx,
                                0.05,
                                RowSpan::new(j * nx, i, i + 1),
                                &a,
                                &mut RowMomentum::new(hr, &mut qxi, &mut qyi),
                            );
                        }
                        assert_eq!(
                            (qx[i].to_bits(), qy[i].to_bits()),
                            (qxi[i].to_bits(), qyi[i].to_bits()),
                            "explicit {:?}, snowballs {snowballs}, pass {pass}, cell ({i}, {j})",
                            sc.friction,
                        );
                    }
                }
            }
            if snowballs && granular.is_some() {
                assert!(
                    memo_c1.iter().any(|&c1| c1 > 0.0),
                    "{:?}: some cells carried snowballs",
                    sc.friction
                );
            }
        }
    }

    /// Rows with dry, resting, moving and too fast cells, an infinite and a NaN one in some,
    /// on a thalweg with gaps, over peaks and arrival times partly set: the statistics of whole
    /// rows, four cells at a time where four remain, are bit for bit those of the same cells
    /// taken one by one (`stat_cell`), every sum, maximum, extent, front and first bad cell,
    /// every peak and arrival time.
    #[test]
    #[allow(clippy::needless_range_loop)]
    fn four_lane_statistics_are_the_one_cell_statistics_bit_for_bit() {
        use rand::rngs::StdRng;
        use rand::{Rng, SeedableRng};
        let mut rng = StdRng::seed_from_u64(0x5851_f42d_4c95_7f2d);
        let (nx, ny) = (31, 24);
        let n = nx * ny;
        let geom = GridGeom::new(nx, ny, 0.0, 0.0, 5.0);
        let dem = Raster {
            geom,
            data: (0..n)
                .map(|c| -2.0 * (c % nx) as f64 + 4.0 * rng.random::<f64>())
                .collect(),
        };
        let mut sc = scene_on(
            dem,
            vec![0.0; n],
            Friction::Coulomb { mu: 0.3 },
            Order::First,
            1.0,
        );
        sc.numerics.max_speed_m_s = 40.0;
        sc.front_depth_m = 0.5;
        sc.thalweg_s = Some(
            (0..n)
                .map(|_| {
                    if rng.random_range(0..5) == 0 {
                        f64::NAN
                    } else {
                        1000.0 * rng.random::<f64>()
                    }
                })
                .collect(),
        );
        let opts = RunOptions::default();
        let sim = Sim::new(&sc, &opts).unwrap();
        let field = |rng: &mut StdRng, scale: f64| -> Vec<f64> {
            (0..nx)
                .map(|_| match rng.random_range(0..6) {
                    0 => 0.0,
                    _ => scale * rng.random::<f64>(),
                })
                .collect()
        };
        let bits = |s: &Stats| {
            (
                [
                    s.volume,
                    s.at_rest_volume,
                    s.moving_volume,
                    s.ke,
                    s.max_speed,
                    s.max_depth,
                    s.front,
                ]
                .map(f64::to_bits),
                s.wet,
                s.live,
                s.bad.map(|(c, b)| (c, format!("{b:?}"))),
            )
        };
        for j in 0..ny {
            let steps = j % 3 / 2;
            let ctx = row_ctx(&sim.m, &sc, &sim.thr, 7.5, steps, None, None, None, None);
            let hr = field(&mut rng, 2.0);
            // A quarter at rest, the others at up to 21 m/s, one in five rows too fast.
            let (mut qxr, mut qyr) = (vec![0.0; nx], vec![0.0; nx]);
            for i in 0..nx {
                if rng.random_range(0..4) > 0 {
                    qxr[i] = hr[i] * 30.0 * (rng.random::<f64>() - 0.5);
                    qyr[i] = hr[i] * 30.0 * (rng.random::<f64>() - 0.5);
                }
            }
            match j % 5 {
                1 => qxr[5 + j % 7] = f64::INFINITY,
                2 => qxr[9 + j % 5] = 60.0 * hr[9 + j % 5],
                3 => qyr[13] = f64::NAN,
                _ => {}
            }
            let (lo, hi) = (1 + j % 3, nx - 1 - j % 4);
            // Half the rows with resting wet cells either side, half without.
            let wet = if j % 4 < 2 { (0, nx) } else { (lo, hi) };
            let peaks = |rng: &mut StdRng| -> Vec<f64> {
                let mut v = vec![f64::NAN; n];
                for x in &mut v[j * nx..(j + 1) * nx] {
                    *x = match rng.random_range(0..3) {
                        0 => f64::NAN,
                        _ => 5.0 * rng.random::<f64>(),
                    };
                }
                v
            };
            let start: [Vec<f64>; 5] = std::array::from_fn(|_| peaks(&mut rng));
            // Four at a time, through `stats_row`.
            let mut got = start.clone();
            let mut rows: Vec<Stats> = (0..ny).map(|_| Stats::empty()).collect();
            let [pd, ps, pp, ar, sp] = &mut got;
            let o = StatPtrs {
                pd: Sp::new(pd),
                ps: Sp::new(ps),
                pp: Sp::new(pp),
                ar: Sp::new(ar),
                sp: Sp::new(sp),
                rows: Sp::new(&mut rows),
            };
            stats_row(&ctx, &o, j, lo, hi, wet, &hr, &qxr, &qyr);
            // One by one.
            let mut want = start.clone();
            let row = j * nx..(j + 1) * nx;
            let [pd, ps, pp, ar, sp] = &mut want;
            let m = &sim.m;
            let r = row.start;
            speeds_row(
                &hr[lo..hi],
                &qxr[lo..hi],
                &qyr[lo..hi],
                &sim.thr[r + lo..r + hi],
                &m.zx[r + lo..r + hi],
                &m.zy[r + lo..r + hi],
                &mut sp[r + lo..r + hi],
            );
            let mut s = Stats::empty();
            for i in wet.0..lo {
                resting_cell(&ctx, &mut s, r + i, i, hr[i]);
            }
            let mut peaks = Peaks {
                pd: &mut pd[row.clone()],
                ps: &mut ps[row.clone()],
                pp: &mut pp[row.clone()],
                ar: &mut ar[row.clone()],
            };
            for i in lo..hi {
                let v = sp[r + i];
                stat_cell(&ctx, &mut s, &mut peaks, r, i, hr[i], qxr[i], qyr[i], v);
            }
            for i in hi..wet.1 {
                resting_cell(&ctx, &mut s, r + i, i, hr[i]);
            }
            assert_eq!(bits(&rows[j]), bits(&s), "statistics of row {j}");
            for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                let b = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    b(&g[row.clone()]),
                    b(&w[row.clone()]),
                    "array {k} of row {j}"
                );
            }
        }
    }

    /// One Coulomb friction step (μ = 0.3, dt = 0.01 s) of H = 2 m moving at 20 m/s along x at
    /// the apex of a parabolic bed z = ±(x − x₀)²/(2R): the momentum loses dt μ H g_n with
    /// g_n = g + κu² (κ = ±1/R, θ = 0 at the apex; exact on a quadratic), g without
    /// `numerics.curvature`, and (almost) nothing where u²/R > g would lift the flow off the
    /// crest (g_n at its floor).
    #[test]
    fn friction_feels_the_bed_curvature() {
        let (h, u, dt, mu) = (2.0, 20.0, 0.01, 0.3);
        for (sign, r, curvature) in [
            (1.0, 50.0, true),
            (-1.0, 50.0, true),
            (-1.0, 50.0, false),
            (-1.0, 10.0, true),
        ] {
            let geom = GridGeom::new(21, 5, 0.0, 0.0, 5.0);
            let mut dem = Raster {
                geom: geom.clone(),
                data: vec![0.0; 105],
            };
            for j in 0..5 {
                for i in 0..21 {
                    let x = geom.center(i, j).0 - 52.5;
                    dem.data[j * 21 + i] = sign * x * x / (2.0 * r);
                }
            }
            let mut sc = scene_on(
                dem,
                vec![0.0; 105],
                Friction::Coulomb { mu },
                Order::Second,
                1.0,
            );
            sc.numerics.curvature = curvature;
            let opts = RunOptions::default();
            let sim = Sim::new(&sc, &opts).unwrap();
            let ctx = row_ctx(
                &sim.m,
                &sc,
                &sim.thr,
                0.0,
                0,
                None,
                sim.curv.as_ref(),
                None,
                None,
            );
            let (row0, i) = (2 * 21, 10);
            assert_eq!(sim.m.tan[row0 + i], 0.0, "the apex is flat");
            let hr = vec![h; 21];
            let (mut qx, mut qy) = (vec![h * u; 21], vec![0.0; 21]);
            friction_row(
                &ctx,
                dt,
                RowSpan::new(row0, i, i + 1),
                &mut RowMomentum::new(&hr, &mut qx, &mut qy),
            );
            let gn = if curvature {
                (G + sign * u * u / r).max(crate::solver::curvature::LIFT_OFF * G)
            } else {
                G
            };
            let want = h * u - dt * mu * h * gn;
            assert!(
                (qx[i] - want).abs() <= 1e-12 * h * u,
                "sign {sign}, R {r}, curvature {curvature}: {} vs {want}",
                qx[i]
            );
            assert_eq!(qy[i], 0.0);
        }
    }
}
