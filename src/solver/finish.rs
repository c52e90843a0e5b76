//! The end of each step, per row: the implicit friction (`friction_row`) and the statistics
//! (`stats_row`: peaks, arrival, finiteness and divergence checks, volumes, kinetic energy, the
//! wet extent), either fused into the last update pass or as a pass of their own; then their
//! reduction in row order and the checks.

use super::curvature::Curvature;
use super::metric::Metric;
use super::rows::Sp;
use super::{Sim, SolverError};
use crate::physics::coulomb::Coulomb;
use crate::physics::granular::{GranularLaw, c1_of_nu};
use crate::physics::resistance::drag_momentum;
use crate::physics::select::max;
use crate::physics::voellmy::Voellmy;
use crate::physics::{BasalState, Friction, FrictionLaw, G};
use crate::scene::Scene;

/// Statistics of one row, then of the region (`Sim::sum_rows`).
pub(super) struct Stats {
    pub(super) volume: f64,
    pub(super) at_rest_volume: f64,
    pub(super) ke: f64,
    pub(super) max_speed: f64,
    pub(super) max_depth: f64,
    pub(super) front: f64,
    /// First and last column holding material.
    pub(super) wet: Option<(usize, usize)>,
    /// First and last live column (flowing, or with momentum: `region.rs`).
    pub(super) live: Option<(usize, usize)>,
    pub(super) bad: Option<(usize, bool, f64)>,
}

impl Stats {
    pub(super) fn empty() -> Self {
        Self {
            volume: 0.0,
            at_rest_volume: 0.0,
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

/// Backward-Euler friction on the momentum magnitude of cells `lo..hi` of a row, direction
/// kept. Friction per unit horizontal area on the horizontal momentum is g H cosθ μ_b · v/|u_s|;
/// with `numerics.curvature`, g cosθ is the normal acceleration g_n of `curvature.rs` (chosen
/// once per row, so that a scene without it runs the loop it always ran).
#[allow(clippy::too_many_arguments)]
#[inline]
pub(super) fn friction_row(
    cx: &RowCtx,
    dt: f64,
    row0: usize,
    lo: usize,
    hi: usize,
    hr: &[f64],
    qxr: &mut [f64],
    qyr: &mut [f64],
) {
    // The law chosen once per row, not per cell: each law's loop then computes only what that
    // law reads of the basal state (Voellmy and Coulomb read no speed, no c1).
    match cx.law {
        Friction::Coulomb { mu } => {
            let law = Coulomb { mu: *mu };
            friction_law_row(cx, &law, dt, row0, lo, hi, hr, qxr, qyr)
        }
        Friction::Voellmy { mu, xi } => {
            let law = Voellmy { mu: *mu, xi: *xi };
            friction_law_row(cx, &law, dt, row0, lo, hi, hr, qxr, qyr)
        }
        Friction::Granular(g) => friction_law_row(cx, &g.law, dt, row0, lo, hi, hr, qxr, qyr),
    }
    if let Some(r) = cx.res {
        drag_cells(cx, r, dt, row0, lo, hi, hr, qxr, qyr);
    }
}

/// The forest's drag after the basal friction, backward Euler like it (operator splitting
/// within the one implicit step): τ_res = ρ c_res |u|² per unit bed area becomes, on the
/// horizontal momentum m = |q|, dm/dt = −c_res rr m²/(cosθ H²) (rr = |u|/|v|, the same
/// projection as the friction's), solved by `physics::resistance::drag_momentum`: direction
/// kept, magnitude in [0, m*]. A cell whose depth or speed passes the destruction limits loses
/// its forest for good (its coefficient set to 0) and feels no drag from then on.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn drag_cells(
    cx: &RowCtx,
    r: ResCtx,
    dt: f64,
    row0: usize,
    lo: usize,
    hi: usize,
    hr: &[f64],
    qxr: &mut [f64],
    qyr: &mut [f64],
) {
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
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn friction_law_row<L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    dt: f64,
    row0: usize,
    lo: usize,
    hi: usize,
    hr: &[f64],
    qxr: &mut [f64],
    qyr: &mut [f64],
) {
    if cx.curv.is_some() {
        friction_cells::<true, L>(cx, law, dt, row0, lo, hi, hr, qxr, qyr)
    } else {
        friction_cells::<false, L>(cx, law, dt, row0, lo, hi, hr, qxr, qyr)
    }
}

/// `friction_row`'s loop; `CURV` (with `cx.curv` given) adds the centrifugal term.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn friction_cells<const CURV: bool, L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    dt: f64,
    row0: usize,
    lo: usize,
    hi: usize,
    hr: &[f64],
    qxr: &mut [f64],
    qyr: &mut [f64],
) {
    let m = cx.m;
    // SAFETY: only the task of this row calls this for the row (rows.rs contract).
    let mut memo = cx
        .memo
        .as_ref()
        .map(|mc| unsafe { (mc.c1.slice(row0, m.nx), mc.ks.slice(row0, m.nx), mc.law) });
    for i in lo..hi {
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
        let k_sum = memo
            .as_mut()
            .map(|(mc1, mks, law)| super::snow::memo_k_sum(law, &mut mc1[i], &mut mks[i], c1));
        let state = BasalState {
            h: h * cos,
            speed: ms * rr / h,
            cos_theta: cos_n,
            tan_theta: m.tan[c],
            c1,
            k_sum,
        };
        let mm = law.implicit_momentum(ms, dt * G * h * cos_n / rr, rr / h, &state);
        let f = mm / ms;
        qxr[i] = qx * f;
        qyr[i] = qy * f;
    }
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
    let area = cx.area;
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
    for i in lo..hi {
        let c = row0 + i;
        let h = hr[i];
        let (qx, qy) = (qxr[i], qyr[i]);
        if !(h.is_finite() && qx.is_finite() && qy.is_finite()) {
            s.bad.get_or_insert((c, true, 0.0));
            continue;
        }
        if h <= 0.0 {
            continue;
        }
        extend(&mut s.wet, i);
        let moving = qx != 0.0 || qy != 0.0;
        if moving || h >= cx.thr[c] {
            extend(&mut s.live, i);
        }
        let depth = h * m.cos[c];
        let speed = sp[i];
        s.volume += h * area;
        let resting = cx.steps > 0 && !moving;
        if resting {
            s.at_rest_volume += h * area;
        }
        s.ke += 0.5 * h * area * speed * speed;
        s.max_speed = max(s.max_speed, speed);
        s.max_depth = max(s.max_depth, depth);
        if s.bad.is_none() && speed > cx.max_speed {
            s.bad = Some((c, false, speed));
        }
        pd[i] = max(pd[i], depth);
        ps[i] = max(ps[i], speed);
        pp[i] = max(pp[i], cx.rho * speed * speed * 1e-3);
        if depth > cx.front_h {
            if ar[i].is_nan() {
                ar[i] = cx.t;
            }
            if let Some(ts) = cx.thal {
                let sv = ts[c];
                if sv.is_finite() && (s.front.is_nan() || sv > s.front) {
                    s.front = sv;
                }
            }
        }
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
        self.finish_pass_with(dt, true, t, steps)
    }

    /// Friction (when `dt` is given) and, when `stats`, the statistics, as a separate pass.
    pub(super) fn finish_pass_with(&mut self, dt: Option<f64>, stats: bool, t: f64, steps: usize) {
        let stp = self.stat_ptrs();
        let res = self.res_ctx();
        let nx = self.m.nx;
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
                friction_row(&ctx, dt, j * nx, lo, hi, hr, qxr, qyr);
            }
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
    fn bad_cell_error(&self, (c, nonfinite, speed): (usize, bool, f64)) -> SolverError {
        let (nx, t) = (self.m.nx, self.t);
        let g = &self.sc.dem.geom;
        let (i, j) = (c % nx, c / nx);
        let (x, y) = g.center(i, j);
        if nonfinite {
            SolverError::NonFinite {
                i,
                j,
                x,
                y,
                t,
                steps: self.steps,
            }
        } else {
            SolverError::Diverged {
                speed,
                limit: self.sc.numerics.max_speed_m_s,
                i,
                j,
                x,
                y,
                t,
            }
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
            friction_row(&ctx, dt, row0, i, i + 1, &hr, &mut qx, &mut qy);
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
