//! What a row pass of the step's end needs: the read-only context of a row's friction and
//! statistics (`RowCtx`, built by `row_ctx`), the span of cells it works on and the row's
//! depth and momentum, and the rounding of a row to the state's precision (`hold`).

use super::Precision;
use super::curvature::Curvature;
use super::metric::Metric;
use super::rows::Sp;
use crate::physics::Friction;
use crate::physics::granular::GranularLaw;
use crate::scene::Scene;

/// Everything the friction + statistics of one row need (read-only).
pub(super) struct RowCtx<'a> {
    pub(super) m: &'a Metric,
    pub(super) law: &'a Friction,
    pub(super) thr: &'a [f64],
    pub(super) thal: Option<&'a [f64]>,
    pub(super) area: f64,
    pub(super) rho: f64,
    pub(super) front_h: f64,
    pub(super) max_speed: f64,
    /// A cell faster than this (m/s) is moving (`Scene::stop_speed_m_s`).
    pub(super) stop_speed: f64,
    /// Time and step count after the step (for arrival and rest).
    pub(super) t: f64,
    pub(super) steps: usize,
    /// H·ν per cell (ν = n∞/n_b) when snowballs form, for c1 in the friction law.
    pub(super) n: Option<&'a [f64]>,
    pub(super) cs0: f64,
    pub(super) d_ratio: f64,
    /// The bed's curvature, with `numerics.curvature`.
    pub(super) curv: Option<&'a Curvature>,
    /// The forest, with `[[resistance]]`.
    pub(super) res: Option<ResCtx>,
    /// ΣK per cell, with snowballs (`snow::memo_k_sum`).
    pub(super) memo: Option<MemoCtx<'a>>,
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
    pub(super) c: Sp<f64>,
    pub(super) depth_m: f64,
    pub(super) speed_m_s: f64,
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
