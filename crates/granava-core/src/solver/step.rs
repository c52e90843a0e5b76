//! One time step, as named steps: the still-cell marks, per stage the primitives, limited slopes
//! and y-face fluxes (`prepare`), the x-face fluxes fused with the cell update (`update`), the
//! number-density transport; then the inflow, the friction, the snow processes and the
//! statistics (`end_of_step`, or fused into the last update), and the next region.

use super::context::{MemoCtx, RowMomentum, RowSpan, hold, row_ctx};
use super::finish::{Stats, stats_row};
use super::friction::{explicit_friction_row, friction_row};
use super::kernel::{self, Dir, Fields, Flux, SlopeSet, Slopes, View};
use super::lanes::{self, f64x4};
use super::metric::Metric;
use super::rows::Sp;
use super::{Profile, Sim, SolverError};
use crate::physics::Friction;
use crate::scene::Order;

/// Per-row results of a face pass: the largest wave speed, the outflow rate per metre of face.
#[derive(Clone, Copy, Default)]
pub(super) struct RowOut {
    smax: f64,
    out: f64,
    /// What leaves through the row's boundary faces of the number density N (`NumberRow`).
    n_out: f64,
    /// The part of `out` through faces on the grid's edge (the rest goes into NODATA).
    edge: f64,
}

/// The largest wave speed, the outflow rate (m³/s) and the number density's outflow (per metre
/// of face) of the face rows `rows`, reduced in row order; and the outflow rate (m³/s) across
/// the grid's edge.
fn reduce_rows(rows: &[RowOut], dx: f64) -> ((f64, f64, f64), f64) {
    let mut smax: f64 = 0.0;
    let (mut out, mut n_out, mut edge) = (0.0, 0.0, 0.0);
    for r in rows {
        smax = smax.max(r.smax);
        out += r.out;
        n_out += r.n_out;
        edge += r.edge;
    }
    ((smax, out * dx, n_out), edge * dx)
}

/// The primitive state seen by the x-sweep and by the y-sweep (normal and tangential velocity
/// swapped).
fn views<'b>(
    p: &'b Fields,
    bed: &'b [f64],
    still: &'b [bool],
    second_order: bool,
    static_limit: f64,
) -> (View<'b>, View<'b>) {
    let vx = View {
        hw: &p.h,
        un: &p.qx,
        ut: &p.qy,
        bed,
        second_order,
        static_limit,
        still,
    };
    let vy = View {
        hw: &p.h,
        un: &p.qy,
        ut: &p.qx,
        bed,
        second_order,
        static_limit,
        still,
    };
    (vx, vy)
}

/// Read-only view of a direction's slopes.
fn slopes(s: &SlopeSet, second_order: bool) -> Slopes<'_> {
    Slopes {
        h: &s.h,
        e: &s.e,
        u: &s.u,
        t: &s.t,
        second_order,
    }
}

/// Fluxes as rows of four numbers (m, ml, mr, t), for `lanes::columns`.
fn rows4(f: &[Flux]) -> &[[f64; 4]] {
    bytemuck::cast_slice(f)
}

/// What the cell update of a row reads: fluxes, slopes for the well-balancing source, the state
/// the stage starts from.
struct CellUpdate<'b> {
    m: &'b Metric,
    p: &'b Fields,
    sx: &'b SlopeSet,
    sy: &'b SlopeSet,
    fy: &'b [Flux],
    src: &'b Fields,
    /// dt/Δx.
    r: f64,
    second: bool,
    stage2: bool,
}

impl CellUpdate<'_> {
    /// Cells `lo..hi` of row j: flux differences plus the centred well-balancing source
    /// −k H (σ_η − σ_H)/Δx and the metric's cross source −k_xy H σ_η/Δx of the other
    /// direction (`metric`), into the row slices `hr`, `qxr`, `qyr` of the stage's output.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn row(
        &self,
        j: usize,
        lo: usize,
        hi: usize,
        frow: &[Flux],
        hr: &mut [f64],
        qxr: &mut [f64],
        qyr: &mut [f64],
    ) {
        let (m, p, sx, sy, fy, src) = (self.m, self.p, self.sx, self.sy, self.fy, self.src);
        let (r, second, stage2) = (self.r, self.second, self.stage2);
        let nx = m.nx;
        let row0 = j * nx;
        let fyl = &fy[j * nx..(j + 1) * nx];
        let fyr = &fy[(j + 1) * nx..(j + 2) * nx];
        let ph = &p.h[row0..row0 + nx];
        let (kx, ky) = (&m.kx[row0..row0 + nx], &m.ky[row0..row0 + nx]);
        let kxy = &m.kxy[row0..row0 + nx];
        let (shx, sex) = (&sx.h[row0..row0 + nx], &sx.e[row0..row0 + nx]);
        let (shy, sey) = (&sy.h[row0..row0 + nx], &sy.e[row0..row0 + nx]);
        let (sh, sqx, sqy) = (
            &src.h[row0..row0 + nx],
            &src.qx[row0..row0 + nx],
            &src.qy[row0..row0 + nx],
        );
        let vrow = &m.valid[row0..row0 + nx];
        let zero = f64x4::splat(0.0);
        let (rv, half) = (f64x4::splat(r), f64x4::splat(0.5));
        let (frow4, fyl4, fyr4) = (rows4(frow), rows4(fyl), rows4(fyr));
        // Four valid cells at a time in four lanes where they are: the one-cell loop's
        // operations in its order, its branches as selects, so the same bits (`lanes`).
        let mut i = lo;
        while i < hi {
            if i + 4 > hi || vrow[i..i + 4] != [true; 4] {
                self.cell(j, i, frow, hr, qxr, qyr);
                i += 1;
                continue;
            }
            let ([xlm, _, xlmr, xlt], [xrm, xrml, _, xrt]) =
                (lanes::columns(frow4, i), lanes::columns(frow4, i + 1));
            let ([ylm, _, ylmr, ylt], [yrm, yrml, _, yrt]) =
                (lanes::columns(fyl4, i), lanes::columns(fyr4, i));
            let hc = lanes::four(ph, i);
            let wet = hc.simd_gt(zero);
            let (shxi, shyi) = if second {
                (lanes::four(shx, i), lanes::four(shy, i))
            } else {
                (zero, zero)
            };
            let (ex, ey, kc) = (
                lanes::four(sex, i),
                lanes::four(sey, i),
                lanes::four(kxy, i),
            );
            let sxs = wet.select(-lanes::four(kx, i) * hc * (ex - shxi) - kc * hc * ey, zero);
            let sys = wet.select(-lanes::four(ky, i) * hc * (ey - shyi) - kc * hc * ex, zero);
            let dh = -(xrm - xlm + yrm - ylm);
            let dqx = -(xrml - xlmr + yrt - ylt) + sxs;
            let dqy = -(xrt - xlt + yrml - ylmr) + sys;
            let h1 = lanes::four(sh, i) + rv * dh;
            let qx1 = lanes::four(sqx, i) + rv * dqx;
            let qy1 = lanes::four(sqy, i) + rv * dqy;
            if stage2 {
                lanes::put(hr, i, half * (lanes::four(hr, i) + h1));
                lanes::put(qxr, i, half * (lanes::four(qxr, i) + qx1));
                lanes::put(qyr, i, half * (lanes::four(qyr, i) + qy1));
            } else {
                lanes::put(hr, i, h1);
                lanes::put(qxr, i, qx1);
                lanes::put(qyr, i, qy1);
            }
            i += 4;
        }
    }

    /// Cell i of row j, as `row` (nothing where the cell is NODATA).
    #[inline(always)]
    fn cell(
        &self,
        j: usize,
        i: usize,
        frow: &[Flux],
        hr: &mut [f64],
        qxr: &mut [f64],
        qyr: &mut [f64],
    ) {
        let (m, p, sx, sy, fy, src) = (self.m, self.p, self.sx, self.sy, self.fy, self.src);
        let (r, second, stage2) = (self.r, self.second, self.stage2);
        let nx = m.nx;
        let c = j * nx + i;
        if !m.valid[c] {
            return;
        }
        let (xl, xr) = (frow[i], frow[i + 1]);
        let (yl, yr) = (fy[c], fy[c + nx]);
        let hc = p.h[c];
        let (mut sxs, mut sys) = (0.0, 0.0);
        if hc > 0.0 {
            // First order never writes σ_H (zero): skip reading it.
            let (shxi, shyi) = if second {
                (sx.h[c], sy.h[c])
            } else {
                (0.0, 0.0)
            };
            // The diagonal of K: its pressure part is in the face fluxes (½k H² at the faces),
            // the rest here. The cross coefficient has no flux part: all of −k_xy H ∂η̃ is a
            // source, from the same limited surface differences σ_η (zero on a lake at rest).
            let (ex, ey, kc) = (sx.e[c], sy.e[c], m.kxy[c]);
            sxs = -m.kx[c] * hc * (ex - shxi) - kc * hc * ey;
            sys = -m.ky[c] * hc * (ey - shyi) - kc * hc * ex;
        }
        let dh = -(xr.m - xl.m + yr.m - yl.m);
        let dqx = -(xr.ml - xl.mr + yr.t - yl.t) + sxs;
        let dqy = -(xr.t - xl.t + yr.ml - yl.mr) + sys;
        let (h1, qx1, qy1) = (src.h[c] + r * dh, src.qx[c] + r * dqx, src.qy[c] + r * dqy);
        if stage2 {
            hr[i] = 0.5 * (hr[i] + h1);
            qxr[i] = 0.5 * (qxr[i] + qx1);
            qyr[i] = 0.5 * (qyr[i] + qy1);
        } else {
            hr[i] = h1;
            qxr[i] = qx1;
            qyr[i] = qy1;
        }
    }
}

impl Sim<'_> {
    /// Runs `f` and, with `--profile`, adds its wall time to the part `slot` picks.
    fn timed<R>(
        &mut self,
        slot: fn(&mut Profile) -> &mut f64,
        f: impl FnOnce(&mut Self) -> R,
    ) -> R {
        let t0 = self.prof.as_ref().map(|_| std::time::Instant::now());
        let r = f(self);
        if let (Some(p), Some(t0)) = (self.prof.as_mut(), t0) {
            *slot(p) += t0.elapsed().as_secs_f64();
        }
        r
    }

    /// One time step (retried with a smaller step if the waves found exceed the CFL limit),
    /// then inflow, friction, the processes and the statistics.
    pub(super) fn step(&mut self, dt: f64) -> Result<Stats, SolverError> {
        let cfl = self.sc.numerics.cfl;
        let second = self.sc.numerics.order == Order::Second;
        let dx = self.m.dx;
        self.timed(|p| &mut p.region_s, Self::mark_still);
        let (sy1, oy1) = self.timed(|p| &mut p.primitives_slopes_yfaces_s, |s| s.prepare(false));
        if self.snow.n_on {
            self.timed(|p| &mut p.processes_s, |s| s.number_nu(false));
        }
        let (dt, s1, out1, n_out1) =
            self.timed(|p| &mut p.xfaces_update_s, |s| s.first_stage(dt, sy1));
        let out1 = out1 + oy1;
        let edge1 = self.edge_rate.0 + self.edge_rate.1;
        let inflow_active = self
            .sc
            .inflow
            .as_ref()
            .is_some_and(|inf| inf.duration_s.min(self.t + dt) - self.t > 0.0);
        let w1 = if second { 0.5 * dt } else { dt };
        self.snow.book_number_outflow(w1, n_out1, self.m.dx);
        let (smax, fused) = if second {
            self.second_stage(dt, s1, (out1, edge1), inflow_active)
        } else {
            std::mem::swap(&mut self.a, &mut self.b);
            if self.snow.n_on {
                std::mem::swap(&mut self.snow.na, &mut self.snow.nb);
            }
            self.outflow += dt * out1;
            self.outflow_edge += dt * edge1;
            (s1, false)
        };
        self.dt_next = if smax > 0.0 {
            cfl * dx / smax
        } else {
            f64::INFINITY
        };
        if !fused {
            // First order: its last pass also copies the region into the stage buffer.
            self.end_of_step(dt, !second);
        }
        self.t += dt;
        self.steps += 1;
        self.timed(|p| &mut p.region_s, Self::reduce_stats)
    }

    /// The first stage b = a + dt·L(a), retried with a smaller `dt` while the fastest wave
    /// breaks the positivity limit; returns the `dt` taken, the fastest wave, and the x-faces'
    /// outflow rates of mass and number density.
    fn first_stage(&mut self, mut dt: f64, sy1: f64) -> (f64, f64, f64, f64) {
        let cfl = self.sc.numerics.cfl;
        let dx = self.m.dx;
        loop {
            let (sx1, ox1, nx1) = self.update(dt, false, None);
            let s1 = sx1.max(sy1);
            // Positivity of the 2-D scheme needs s·dt/dx ≤ ½; accept up to that, aim at `cfl`.
            if s1 * dt > 0.5 * dx * (1.0 + 1e-9) {
                dt = cfl * dx / s1;
                if let Some(p) = self.prof.as_mut() {
                    p.cfl_retries += 1;
                }
                continue;
            }
            break (dt, s1, ox1, nx1);
        }
    }

    /// The second stage of SSP-RK2, with friction and statistics fused into its update when
    /// nothing comes between (no inflow, no processes, no profiling); books the step's outflow.
    /// Returns the fastest wave of both stages and whether the end of the step was fused.
    fn second_stage(
        &mut self,
        dt: f64,
        s1: f64,
        (out1, edge1): (f64, f64),
        inflow_active: bool,
    ) -> (f64, bool) {
        let procs = self.snow.active;
        let (sy2, oy2) = self.timed(|p| &mut p.primitives_slopes_yfaces_s, |s| s.prepare(true));
        if self.snow.n_on {
            self.timed(|p| &mut p.processes_s, |s| s.number_nu(true));
        }
        let finish = (!inflow_active && !procs && self.prof.is_none())
            .then_some((self.t + dt, self.steps + 1));
        let (sx2, ox2, nx2) =
            self.timed(|p| &mut p.xfaces_update_s, |s| s.update(dt, true, finish));
        self.snow.book_number_outflow(0.5 * dt, nx2, self.m.dx);
        self.outflow += 0.5 * dt * (out1 + (ox2 + oy2));
        self.outflow_edge += 0.5 * dt * (edge1 + (self.edge_rate.0 + self.edge_rate.1));
        (s1.max(sx2.max(sy2)), finish.is_some())
    }

    /// Inflow, friction, [the processes,] statistics, when not fused into the last update.
    fn end_of_step(&mut self, dt: f64, sync: bool) {
        self.timed(|p| &mut p.processes_s, |s| s.inflow(dt));
        let (t_after, steps_after) = (self.t + dt, self.steps + 1);
        let procs = self.snow.active;
        if procs || self.prof.is_some() {
            // Friction of every row, [the processes,] then the statistics: per row the same
            // operations in the same order as the fused pass.
            self.timed(
                |p| &mut p.friction_s,
                |s| s.finish_pass_with(Some(s.friction_dt(dt)), false, false, t_after, steps_after),
            );
            if procs {
                self.timed(
                    |p| &mut p.processes_s,
                    |s| {
                        s.processes(dt);
                        s.refresh_metric();
                    },
                );
            }
            self.timed(
                |p| &mut p.statistics_s,
                |s| s.finish_pass_with(None, true, sync, t_after, steps_after),
            );
        } else {
            self.finish_pass_with(Some(self.friction_dt(dt)), true, sync, t_after, steps_after);
        }
    }

    /// The friction step at the end of a step of `dt`: all of it under first order (forward
    /// Euler, friction split after it); under SSP-RK2 half of it, on the combination
    /// ½a + ½(b + dt L(b)) whose b already had friction over dt (`update`). For a friction
    /// independent of the speed (Coulomb, every law's yield part) that is Heun's method on
    /// driving and friction together, exact for a block sliding at constant deceleration,
    /// where friction split after the step made the position lag by ½ μ g cosθ t dt.
    pub(super) fn friction_dt(&self, dt: f64) -> f64 {
        if self.sc.numerics.order == Order::Second {
            0.5 * dt
        } else {
            dt
        }
    }

    /// Primitive variables of `a` or `b` over the region, their limited slopes over the halo,
    /// and the y-face fluxes; returns the y-faces' (max wave speed, outflow rate m³/s).
    fn prepare(&mut self, from_b: bool) -> (f64, f64) {
        self.primitives(from_b);
        self.limited_slopes();
        self.y_faces()
    }

    /// Rows the primitives pass must visit: this region's and the last one's (whose leftovers
    /// outside this region it zeroes).
    fn primitive_rows(&self) -> (usize, usize) {
        let (reg, prev) = (&self.reg, self.prim_j);
        if prev.0 >= prev.1 {
            (reg.j0, reg.j1)
        } else if reg.j0 >= reg.j1 {
            prev
        } else {
            (reg.j0.min(prev.0), reg.j1.max(prev.1))
        }
    }

    /// Primitive variables (flowing depth, velocity) of `a` or `b` over the region; zeroes what
    /// an earlier, larger region left outside this one.
    fn primitives(&mut self, from_b: bool) {
        let nx = self.m.nx;
        let (ja, jb) = self.primitive_rows();
        let reg = &self.reg;
        let u = if from_b { &self.b } else { &self.a };
        let thr = &self.thr;
        let (ph, pu, pv) = (
            Sp::new(&mut self.prim.h),
            Sp::new(&mut self.prim.qx),
            Sp::new(&mut self.prim.qy),
        );
        let (plo, phi) = (&self.prim_lo, &self.prim_hi);
        self.team.rows(ja, jb, &reg.cum, reg.cells, |j| {
            let r0 = j * nx;
            // SAFETY: row j is this task's (rows.rs contract).
            let (hw, uu, vv) = unsafe { (ph.slice(r0, nx), pu.slice(r0, nx), pv.slice(r0, nx)) };
            let (lo, hi) = (reg.lo[j], reg.hi[j]);
            let (olo, ohi) = (plo[j], phi[j]);
            if olo < ohi {
                let mut zero = |a: usize, b: usize| {
                    if a < b {
                        hw[a..b].fill(0.0);
                        uu[a..b].fill(0.0);
                        vv[a..b].fill(0.0);
                    }
                };
                if lo < hi {
                    zero(olo, ohi.min(lo));
                    zero(olo.max(hi), ohi);
                } else {
                    zero(olo, ohi);
                }
            }
            if lo < hi {
                kernel::primitives_row(
                    &u.h[r0 + lo..r0 + hi],
                    &u.qx[r0 + lo..r0 + hi],
                    &u.qy[r0 + lo..r0 + hi],
                    &thr[r0 + lo..r0 + hi],
                    &mut hw[lo..hi],
                    &mut uu[lo..hi],
                    &mut vv[lo..hi],
                );
            }
        });
        self.prim_lo.copy_from_slice(&reg.lo);
        self.prim_hi.copy_from_slice(&reg.hi);
        self.prim_j = (reg.j0, reg.j1);
    }

    /// Limited slopes of the primitives, once per cell and direction, over the halo.
    fn limited_slopes(&mut self) {
        let second = self.sc.numerics.order == Order::Second;
        let (m, reg, nx) = (&self.m, &self.reg, self.m.nx);
        let (vx, vy) = views(
            &self.prim,
            &self.bed,
            &self.still,
            second,
            self.static_limit,
        );
        let dxr = Dir {
            faces: &m.fx,
            cstride: 1,
            fstride: 1,
            kcell: &m.kx,
        };
        let dyr = Dir {
            faces: &m.fy,
            cstride: nx,
            fstride: nx,
            kcell: &m.ky,
        };
        let (xh, xe, xu, xt) = (
            Sp::new(&mut self.sx.h),
            Sp::new(&mut self.sx.e),
            Sp::new(&mut self.sx.u),
            Sp::new(&mut self.sx.t),
        );
        let (yh, ye, yu, yt) = (
            Sp::new(&mut self.sy.h),
            Sp::new(&mut self.sy.e),
            Sp::new(&mut self.sy.u),
            Sp::new(&mut self.sy.t),
        );
        self.team.rows(reg.hj0, reg.hj1, &reg.cum, reg.cells, |j| {
            let (lo, hi) = (reg.hlo[j], reg.hhi[j]);
            if lo >= hi {
                return;
            }
            let r0 = j * nx;
            // SAFETY: row j is this task's (rows.rs contract).
            unsafe {
                kernel::slopes_row(
                    &vx,
                    &dxr,
                    r0,
                    j * (nx + 1),
                    lo,
                    hi,
                    xh.slice(r0, nx),
                    xe.slice(r0, nx),
                    xu.slice(r0, nx),
                    xt.slice(r0, nx),
                );
                kernel::slopes_row(
                    &vy,
                    &dyr,
                    r0,
                    r0,
                    lo,
                    hi,
                    yh.slice(r0, nx),
                    ye.slice(r0, nx),
                    yu.slice(r0, nx),
                    yt.slice(r0, nx),
                );
            }
        });
    }

    /// The y-face fluxes over the region; returns their (max wave speed, outflow rate m³/s).
    fn y_faces(&mut self) -> (f64, f64) {
        let second = self.sc.numerics.order == Order::Second;
        let (m, reg, nx) = (&self.m, &self.reg, self.m.nx);
        let (_, vy) = views(
            &self.prim,
            &self.bed,
            &self.still,
            second,
            self.static_limit,
        );
        let sly = slopes(&self.sy, second);
        let fj1 = if reg.j0 < reg.j1 { reg.j1 + 1 } else { reg.j0 };
        let fyp = Sp::new(&mut self.fy);
        let yr = Sp::new(&mut self.yrow);
        self.team.rows(reg.j0, fj1, &reg.cum, reg.cells, |fj| {
            let (lo, hi) = (reg.ylo[fj], reg.yhi[fj]);
            // SAFETY: face row fj is this task's (rows.rs contract).
            let (row, ro) = unsafe { (fyp.slice(fj * nx, nx), &mut yr.slice(fj, 1)[0]) };
            *ro = if lo < hi {
                let (smax, out) = kernel::faces_row(m, &vy, &sly, kernel::Axis::Y, fj, lo..hi, row);
                RowOut {
                    smax,
                    out,
                    n_out: 0.0,
                    // Face rows 0 and ny lie on the grid's edge; the others' boundary faces
                    // border NODATA.
                    edge: if fj == 0 || fj == m.ny { out } else { 0.0 },
                }
            } else {
                RowOut::default()
            };
        });
        let ((smax, out, _), edge) = reduce_rows(&self.yrow[reg.j0..fj1], m.dx);
        self.edge_rate.1 = edge;
        (smax, out)
    }

    /// x-faces and the cell update. `stage2 == false`: b = a + dt·L(a). `stage2 == true`:
    /// a = ½a + ½(b + dt·L(b)). With `finish`, friction and statistics follow on each row
    /// (the caller guarantees no inflow comes between). The number density N moves with the
    /// same fluxes, row by row (`NumberRow`, with snowballs). Returns the x-faces' (max wave
    /// speed, outflow rate m³/s) and N's outflow through the boundary faces (`NumberRow::row`).
    fn update(&mut self, dt: f64, stage2: bool, finish: Option<(f64, usize)>) -> (f64, f64, f64) {
        let second = self.sc.numerics.order == Order::Second;
        let nx = self.m.nx;
        let sc = self.sc;
        let prec = self.opts.precision;
        let stp = self.stat_ptrs();
        let res = self.res_ctx();
        let ctx = finish.map(|(t, steps)| {
            row_ctx(
                &self.m,
                sc,
                &self.thr,
                t,
                steps,
                None,
                self.curv.as_ref(),
                res,
                None,
            )
        });
        let fric_dt = self.friction_dt(dt);
        let memo = match (&sc.friction, self.snow.memo_ptrs()) {
            (Friction::Granular(g), Some((c1, ks))) => Some(MemoCtx {
                c1,
                ks,
                law: &g.law,
            }),
            _ => None,
        };
        let nrow = self.snow.number_row(stage2, &self.m, &self.fy);
        // Friction inside the stages (second order): the first stage's explicit at its source
        // (`explicit_friction_row`), the last update's implicit over dt/2 (`Sim::friction_dt`).
        let fric1 = (second && !stage2).then(|| {
            row_ctx(
                &self.m,
                sc,
                &self.thr,
                self.t,
                self.steps,
                nrow.as_ref().map(|nr| nr.source()),
                self.curv.as_ref(),
                res,
                memo,
            )
        });
        let (m, reg) = (&self.m, &self.reg);
        let (src, dst) = if stage2 {
            (&self.b, &mut self.a)
        } else {
            (&self.a, &mut self.b)
        };
        let (vx, _) = views(
            &self.prim,
            &self.bed,
            &self.still,
            second,
            self.static_limit,
        );
        let slx = slopes(&self.sx, second);
        let cells = CellUpdate {
            m,
            p: &self.prim,
            sx: &self.sx,
            sy: &self.sy,
            fy: &self.fy,
            src,
            r: dt / m.dx,
            second,
            stage2,
        };
        let fxp = Sp::new(&mut self.fx);
        let xr = Sp::new(&mut self.xrow);
        let (dh, dqx, dqy) = (
            Sp::new(&mut dst.h),
            Sp::new(&mut dst.qx),
            Sp::new(&mut dst.qy),
        );
        // With the statistics fused in, every row with material is visited (`region.rs`).
        let (ja, jb) = if ctx.is_some() {
            (reg.sj0, reg.sj1)
        } else {
            (reg.j0, reg.j1)
        };
        self.team.rows(ja, jb, &reg.cum, reg.cells, |j| {
            let (lo, hi) = (reg.lo[j], reg.hi[j]);
            let wet = (reg.wlo[j], reg.whi[j]);
            // SAFETY: row j (cells, x-faces, row outputs) is this task's (rows.rs contract).
            let (frow, ro, hr, qxr, qyr) = unsafe {
                (
                    fxp.slice(j * (nx + 1), nx + 1),
                    &mut xr.slice(j, 1)[0],
                    dh.slice(j * nx, nx),
                    dqx.slice(j * nx, nx),
                    dqy.slice(j * nx, nx),
                )
            };
            if lo >= hi {
                *ro = RowOut::default();
                if let Some(cx) = &ctx {
                    stats_row(cx, &stp, j, lo, hi, wet, hr, qxr, qyr);
                }
                return;
            }
            let (smax, out) = kernel::faces_row(m, &vx, &slx, kernel::Axis::X, j, lo..hi + 1, frow);
            cells.row(j, lo, hi, frow, hr, qxr, qyr);
            hold(prec, lo, hi, hr, qxr, qyr);
            let n_out = nrow
                .as_ref()
                .map_or(0.0, |nr| nr.row(j, lo, hi, frow, cells.r, stage2));
            // Faces 0 and nx of the row lie on the grid's edge, computed when the region
            // reaches them.
            let f0 = j * (nx + 1);
            let mut edge = 0.0;
            if lo == 0 {
                edge += kernel::boundary_outflow(m.fx.kind[f0], frow[0].m);
            }
            if hi == nx {
                edge += kernel::boundary_outflow(m.fx.kind[f0 + nx], frow[nx].m);
            }
            *ro = RowOut {
                smax,
                out,
                n_out,
                edge,
            };
            if let Some(cx) = &fric1 {
                explicit_friction_row(
                    cx,
                    dt,
                    RowSpan::new(j * nx, lo, hi),
                    src,
                    &mut RowMomentum::new(hr, qxr, qyr),
                );
                hold(prec, lo, hi, hr, qxr, qyr);
            }
            if let Some(cx) = &ctx {
                friction_row(
                    cx,
                    fric_dt,
                    RowSpan::new(j * nx, lo, hi),
                    &mut RowMomentum::new(hr, qxr, qyr),
                );
                hold(prec, lo, hi, hr, qxr, qyr);
                stats_row(cx, &stp, j, lo, hi, wet, hr, qxr, qyr);
            }
        });
        self.cell_updates += reg.cells as u64;
        let (r, edge) = reduce_rows(&self.xrow[ja..jb], self.m.dx);
        self.edge_rate.0 = edge;
        r
    }

    /// The inflow hydrograph over the step: fresh material with its momentum into the inflow cells.
    fn inflow(&mut self, dt: f64) {
        let Some(inf) = &self.sc.inflow else { return };
        let active = (inf.duration_s.min(self.t + dt) - self.t).max(0.0);
        if active <= 0.0 {
            return;
        }
        let area = self.m.dx * self.m.dx;
        let u_in = inf.unit_discharge_m2_s / inf.depth_m;
        let (ex, ey) = inf.direction;
        for &(c, len) in &inf.cells {
            let dh = active * inf.unit_discharge_m2_s * len / area;
            let v = u_in / self.m.speed_ratio(c, ex, ey);
            self.a.h[c] += dh;
            self.a.qx[c] += dh * v * ex;
            self.a.qy[c] += dh * v * ey;
            if self.snow.n_on {
                // Inflow is fresh snow: ν = 1.
                self.snow.na[c] += dh;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::{Friction, G};
    use crate::solver::RunOptions;
    use crate::verify::{lake_scene, plane_lake_scene};

    /// A frictionless lake at rest (H + z̃ constant) on a bumpy bed z = f(x) with dry islands,
    /// on a gentle oblique plane and on a steep one (slope 0.56, its fall line 27° off the x
    /// axis: the metric's cross coefficient k_xy is −0.073 g there), each with a shore: one stage
    /// of the scheme (slopes, faces, well-balancing and cross sources) leaves it at rest to
    /// round-off, in both orders, on the static-face path and on the HLL path.
    #[test]
    fn lake_at_rest_stays_at_rest() {
        let eps = f64::EPSILON;
        for order in [Order::First, Order::Second] {
            for (still, lake) in [true, false]
                .into_iter()
                .flat_map(|s| [(s, 0), (s, 1), (s, 2)])
            {
                let sc = match lake {
                    0 => lake_scene(24, 18, 1.0, 0.2, order, false),
                    1 => lake_scene(24, 18, 1.0, 0.2, order, true),
                    _ => plane_lake_scene(24, 18, 1.0, (0.5, 0.25), 2.0, order),
                };
                let opts = RunOptions::default();
                let mut sim = Sim::new(&sc, &opts).unwrap();
                sim.mark_still();
                if !still {
                    sim.still.fill(false);
                }
                let dt = 0.05;
                let (sy, _) = sim.prepare(false);
                let (sx, _, _) = sim.update(dt, false, None);
                assert!(sx.max(sy) > 0.0, "the lake has waves to speak of");
                let hmax = sim.a.h.iter().fold(0.0f64, |a, b| a.max(*b));
                let dry = sim.a.h.iter().filter(|h| **h == 0.0).count();
                assert!(dry > 0 && hmax > 0.5, "dry islands and deep water");
                // Each cell sums a few face values of size ½kH² (momentum) and √(kH)·H (mass),
                // each rounded: tolerances of a few dozen roundings of those, times dt/Δx.
                let r = dt / sim.m.dx;
                let tol_q = 64.0 * eps * r * 0.5 * G * hmax * hmax;
                let tol_h = 64.0 * eps * r * (G * hmax).sqrt() * hmax;
                for c in 0..sim.a.h.len() {
                    let dh = (sim.b.h[c] - sim.a.h[c]).abs();
                    assert!(
                        dh <= tol_h,
                        "{order:?} still {still} lake {lake} cell {c}: ΔH {dh:e}"
                    );
                    let q = sim.b.qx[c].abs().max(sim.b.qy[c].abs());
                    assert!(
                        q <= tol_q,
                        "{order:?} still {still} lake {lake} cell {c}: q {q:e} > {tol_q:e}"
                    );
                }
            }
        }
    }

    /// A uniform layer on a plane along x (h = 1 m slope-normal, θ = 20°, 400 m × 6 m, walls
    /// where flow would enter, open where it leaves) moving at u0 down the slope: away from its
    /// ends it stays uniform, so the volume through the middle face (what came to lie below it
    /// plus what left the domain) is H · width · the distance a block travels, the solver's own
    /// time integration with no spatial error.
    /// Returns that slope distance after `t` (s) at `cfl`, and the size of the step (s) in which
    /// the layer's middle came to rest (0 if it did not).
    fn layer_travel(friction: Friction, u0: f64, t: f64, cfl: f64) -> (f64, f64) {
        use crate::terrain::{GridGeom, Raster};
        let (th, dx, nx, ny) = (20f64.to_radians(), 2.0, 200, 3);
        let mut dem = Raster::filled(GridGeom::new(nx, ny, 0.0, 0.0, dx), 0.0);
        for j in 0..ny {
            for i in 0..nx {
                dem.data[j * nx + i] = -th.tan() * (i as f64 + 0.5) * dx;
            }
        }
        // The DEM's rows run north to south: make the fall line +x whatever the row order.
        let mut sc = crate::verify::scene_on(dem, vec![1.0; nx * ny], friction, Order::Second, t);
        sc.numerics.cfl = cfl;
        let opts = RunOptions::default();
        let mut sim = Sim::new(&sc, &opts).unwrap();
        let h = sim.a.h[nx + nx / 2];
        // Horizontal momentum of slope-parallel speed u0 along the fall line: v = u0 cosθ.
        for c in 0..nx * ny {
            sim.a.qx[c] = sim.a.h[c] * u0 * th.cos();
        }
        let m_down0: f64 = (0..ny)
            .map(|j| sim.a.h[j * nx + nx / 2..(j + 1) * nx].iter().sum::<f64>())
            .sum::<f64>()
            * dx
            * dx;
        let mut stop_dt = 0.0;
        let mut dt = 0.1 * dx / (u0 + 10.0);
        let mid = nx + nx / 2;
        while sim.t < t - 1e-12 {
            let (t0, moving) = (sim.t, sim.a.qx[mid] != 0.0);
            sim.step(dt.min(t - sim.t)).unwrap();
            if moving && sim.a.qx[mid] == 0.0 {
                stop_dt = sim.t - t0;
            }
            dt = sim.dt_next;
        }
        let width = ny as f64 * dx;
        let down = |f: &Fields| -> f64 {
            (0..ny)
                .map(|j| f.h[j * nx + nx / 2..(j + 1) * nx].iter().sum::<f64>())
                .sum::<f64>()
                * dx
                * dx
        };
        let through = down(&sim.a) - m_down0 + sim.outflow;
        (through / (h * width) / th.cos(), stop_dt)
    }

    /// Friction is second order in time (issue #33, item 4). A block decelerating on a Coulomb
    /// plane (μ = tan 30° on 20°, from 12 m/s: stops after 6.1 s): while it slides, the
    /// distance is exact up to round-off at every cfl (Heun on driving with the trapezoidal
    /// friction is exact for a constant deceleration; the friction split after the step ran
    /// ahead by ½ μ g cosθ t dt); after it stops, off by at most the one step it stopped in,
    /// |A| dt²/8. A layer accelerating from 2 m/s under Voellmy's speed-dependent friction
    /// against the closed form u∞ tanh: the measured order over three halvings of cfl ≥ 1.8.
    #[test]
    fn friction_is_second_order_in_time() {
        let th = 20f64.to_radians();
        let mu = 30f64.to_radians().tan();
        let a = G * (th.sin() - mu * th.cos());
        let u0 = 12.0;
        let t_stop = u0 / -a;
        for cfl in [0.4, 0.2, 0.1] {
            let t = 3.0;
            let (x, _) = layer_travel(Friction::Coulomb { mu }, u0, t, cfl);
            let exact = u0 * t + 0.5 * a * t * t;
            assert!(
                (x - exact).abs() < 1e-9 * exact,
                "cfl {cfl}: {x} m after {t} s, exact {exact}"
            );
            let t = t_stop + 1.0;
            let (x, dt) = layer_travel(Friction::Coulomb { mu }, u0, t, cfl);
            let exact = u0 * u0 / (2.0 * -a);
            assert!(dt > 0.0, "cfl {cfl}: the layer came to rest");
            assert!(
                (x - exact).abs() <= -a * dt * dt / 8.0 * 4.0 + 1e-9,
                "cfl {cfl}: {x} m at rest, exact {exact} (dt ≈ {dt})"
            );
        }
        // Voellmy: u' = A − g u²/(ξ H cosθ), u∞² = A ξ H cosθ / g, from u0 < u∞:
        // u = u∞ tanh(k t + atanh(u0/u∞)), k = g u∞/(ξ h); x = (u∞/k) ln(cosh(k t + c)/cosh c).
        let (mu_v, xi) = (0.15, 400.0);
        let av = G * (th.sin() - mu_v * th.cos());
        let hn = 1.0;
        let uinf = (av * xi * hn / G).sqrt();
        let k = G * uinf / (xi * hn);
        let c0 = (2.0 / uinf).atanh();
        let t = 8.0;
        let exact = uinf / k * ((k * t + c0).cosh() / c0.cosh()).ln();
        let errs: Vec<f64> = [0.4, 0.2, 0.1, 0.05]
            .iter()
            .map(|cfl| {
                let (x, _) = layer_travel(Friction::Voellmy { mu: mu_v, xi }, 2.0, t, *cfl);
                (x - exact).abs()
            })
            .collect();
        println!("Voellmy layer, error at cfl 0.4, 0.2, 0.1, 0.05 (m): {errs:?}");
        for w in errs.windows(2) {
            let order = (w[0] / w[1]).log2();
            assert!(order >= 1.8, "errors {errs:?}: order {order:.2}");
        }
    }

    /// `Precision::F32` holds every stored value of H, qx and qy in f32: after the release,
    /// and after every step of a moving dam break (both orders, so both stages' updates and
    /// friction). In f64 the same run holds values that f32 cannot, so the check can fail.
    #[test]
    fn f32_state_holds_every_stored_value_in_f32() {
        use crate::solver::Precision;
        use crate::verify::DamBreak;
        let in_f32 = |f: &Fields| {
            [&f.h, &f.qx, &f.qy].iter().all(|v| {
                v.iter()
                    .all(|x| (*x as f32 as f64).to_bits() == x.to_bits())
            })
        };
        for order in [Order::First, Order::Second] {
            let (sc, _) = DamBreak::standard().scene(1.0, 4, order, 5.0);
            for precision in [Precision::F32, Precision::F64] {
                let opts = RunOptions {
                    precision,
                    ..RunOptions::default()
                };
                let mut sim = Sim::new(&sc, &opts).unwrap();
                let f32_state = precision == Precision::F32;
                assert_eq!(in_f32(&sim.a), f32_state, "{order:?} {precision:?} release");
                let mut held = true;
                for _ in 0..20 {
                    sim.step(0.05).unwrap();
                    held &= in_f32(&sim.a);
                }
                assert!(
                    sim.a.qx.iter().any(|q| q.abs() > 0.1),
                    "the dam break flows"
                );
                assert_eq!(held, f32_state, "{order:?} {precision:?} after 20 steps");
            }
        }
    }

    /// The cell update takes four valid cells at a time in four lanes (`CellUpdate::row`):
    /// every cell of every row, NODATA cells and dry cells among them, both stages and both
    /// orders, gets the bits the one-cell update (`CellUpdate::cell`) gives it, signed zeros
    /// included, and a NODATA cell is left as it was.
    #[test]
    fn four_lane_cell_update_is_the_one_cell_update_bit_for_bit() {
        use crate::terrain::{GridGeom, Raster};
        use rand::rngs::StdRng;
        use rand::{Rng, SeedableRng};
        let (nx, ny) = (23, 6);
        let n = nx * ny;
        let mut rng = StdRng::seed_from_u64(0x2545_f491_4f6c_dd1d);
        let mut next = move || rng.random_range(-1.0..1.0);
        let mut dem = Raster::filled(GridGeom::new(nx, ny, 0.0, 0.0, 5.0), 0.0);
        for j in 0..ny {
            for i in 0..nx {
                // A NODATA cell in some rows' chunks, none in others.
                let nodata = (j % 2 == 0 && i % 9 == 3) || (j == 3 && i == nx - 1);
                let z = if nodata { f64::NAN } else { 40.0 * next() };
                dem.set(i, j, z);
            }
        }
        let m = Metric::new(&dem);
        let field = |next: &mut dyn FnMut() -> f64, dry: bool| -> Vec<f64> {
            (0..n)
                .map(|c| if dry && c % 5 == 1 { 0.0 } else { next() })
                .collect()
        };
        let p = Fields {
            h: field(&mut next, true).iter().map(|h| h.abs()).collect(),
            qx: field(&mut next, false),
            qy: field(&mut next, false),
        };
        let src = Fields {
            h: field(&mut next, false),
            qx: field(&mut next, false),
            qy: field(&mut next, false),
        };
        let slope_set = |next: &mut dyn FnMut() -> f64| SlopeSet {
            h: field(next, false),
            e: field(next, false),
            u: field(next, false),
            t: field(next, false),
        };
        let (sx, sy) = (slope_set(&mut next), slope_set(&mut next));
        let mut flux = |k: usize| -> Vec<Flux> {
            (0..k)
                .map(|_| Flux {
                    m: next(),
                    ml: next(),
                    mr: next(),
                    t: next(),
                })
                .collect()
        };
        let (fy, fx) = (flux(nx * (ny + 1)), flux((nx + 1) * ny));
        let before = field(&mut next, false);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut lanes_used = 0;
        for second in [false, true] {
            for stage2 in [false, true] {
                let cells = CellUpdate {
                    m: &m,
                    p: &p,
                    sx: &sx,
                    sy: &sy,
                    fy: &fy,
                    src: &src,
                    r: 0.37,
                    second,
                    stage2,
                };
                for j in 0..ny {
                    let frow = &fx[j * (nx + 1)..(j + 1) * (nx + 1)];
                    for (lo, hi) in [(0, nx), (1, nx - 2), (5, 14)] {
                        let r0 = j * nx;
                        let mut got = [0, 1, 2].map(|_| before[r0..r0 + nx].to_vec());
                        let mut want = got.clone();
                        let [h, qx, qy] = &mut got;
                        cells.row(j, lo, hi, frow, h, qx, qy);
                        let [h, qx, qy] = &mut want;
                        for i in lo..hi {
                            cells.cell(j, i, frow, h, qx, qy);
                        }
                        for (g, w) in got.iter().zip(&want) {
                            assert_eq!(bits(g), bits(w), "row {j} {lo}..{hi} {second} {stage2}");
                        }
                        for i in lo..hi {
                            if !m.valid[r0 + i] {
                                assert_eq!(got[0][i].to_bits(), before[r0 + i].to_bits());
                            }
                        }
                        lanes_used += (lo..hi)
                            .step_by(4)
                            .filter(|&i| i + 4 <= hi && m.valid[r0 + i..r0 + i + 4] == [true; 4])
                            .count();
                    }
                }
            }
        }
        assert!(lanes_used > 50, "the four-lane path ran {lanes_used} times");
    }
}
