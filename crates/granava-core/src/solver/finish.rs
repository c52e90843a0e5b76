//! The end of each step, per row: the implicit friction (`friction::friction_row`) and the
//! statistics (`stats_row`: peaks, arrival, finiteness and divergence checks, volumes, kinetic
//! energy, the wet extent), either fused into the last update pass or as a pass of their own;
//! then their reduction in row order and the checks.

use super::context::{MemoCtx, ResCtx, RowCtx, RowMomentum, RowSpan, hold, row_ctx};
use super::friction::friction_row;
use super::lanes::{self, f64x4, four, put};
use super::rows::Sp;
use super::{Sim, SolverError};
use crate::physics::Friction;
use crate::physics::select::max;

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
}
