//! The flow solver: one simulation as a pure function from a `Scene` to an `Outcome`. No I/O.
//!
//! Step structure (each stage of SSP-RK2, or the single stage of first order):
//! 1. fluxes through every face of the active box (`kernel`), in parallel by rows;
//! 2. the cell update: flux differences plus the centred well-balancing source;
//! then, once per step, the inflow hydrograph and the implicit friction (which can stop a flow
//! but never reverse it); finally one pass that updates peaks, checks finiteness, positivity and
//! divergence, and shrinks or grows the active box.

pub mod kernel;
pub mod metric;

use rayon::prelude::*;

use crate::physics::{BasalState, FrictionLaw, G};
use crate::scene::{Order, Scene, StopRule};
use kernel::{Bbox, Dir, Fields, Flux, View};
use metric::Metric;

/// Why a run ended normally.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    KineticEnergy,
    Deposited,
    TEnd,
    /// All material left the domain.
    LeftDomain,
}

/// A run that could not be completed.
#[derive(Debug, thiserror::Error)]
pub enum SolverError {
    #[error(
        "non-finite state (NaN or inf) in cell (column {i}, row {j}) at x = {x:.1} m, y = {y:.1} m, t = {t:.3} s after {steps} steps: the run diverged; try numerics.order = \"first\", a smaller numerics.cfl, or check the friction parameters"
    )]
    NonFinite {
        i: usize,
        j: usize,
        x: f64,
        y: f64,
        t: f64,
        steps: usize,
    },
    #[error(
        "diverging run: speed {speed:.1} m/s exceeds numerics.max_speed_m_s = {limit} in cell (column {i}, row {j}) at x = {x:.1} m, y = {y:.1} m, t = {t:.3} s; check the friction parameters, or raise the limit if such speeds are physical"
    )]
    Diverged {
        speed: f64,
        limit: f64,
        i: usize,
        j: usize,
        x: f64,
        y: f64,
        t: f64,
    },
    #[error("the scene is inconsistent: {0}")]
    BadScene(String),
}

/// One row of the time series.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SeriesRow {
    pub t_s: f64,
    pub flowing_volume_m3: f64,
    pub deposited_volume_m3: f64,
    pub eroded_volume_m3: f64,
    pub inflow_volume_m3: f64,
    pub max_speed_m_s: f64,
    pub max_depth_m: f64,
    /// Furthest thalweg position (m) reached by depth above the front threshold; NaN without thalweg.
    pub front_m: f64,
}

/// Fields at a requested time.
#[derive(Clone, Debug)]
pub struct Snapshot {
    pub t_s: f64,
    /// Slope-normal depth (m).
    pub depth: Vec<f64>,
    /// Slope-parallel speed (m/s).
    pub speed: Vec<f64>,
}

/// Volumes (m³) that must balance: flowing + deposited − eroded = released + inflow − outflow.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Budget {
    pub released_m3: f64,
    pub inflow_m3: f64,
    pub eroded_m3: f64,
    pub flowing_m3: f64,
    pub deposited_m3: f64,
    pub outflow_m3: f64,
}

impl Budget {
    /// |flowing + deposited − eroded − released − inflow + outflow| / (released + inflow).
    pub fn rel_error(&self) -> f64 {
        let src = self.released_m3 + self.inflow_m3;
        let r = self.flowing_m3 + self.deposited_m3
            - self.eroded_m3
            - self.released_m3
            - self.inflow_m3
            + self.outflow_m3;
        if src > 0.0 { r.abs() / src } else { r.abs() }
    }
}

/// What one simulation produced. Rasters are on the DEM grid, row 0 south.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub peak_depth: Vec<f64>,
    pub peak_speed: Vec<f64>,
    /// Peak ρU² (kPa).
    pub peak_pressure_kpa: Vec<f64>,
    /// First time (s) the depth exceeded the front threshold; NaN where never.
    pub arrival_s: Vec<f64>,
    /// Final slope-normal depth of material (m): the deposit once everything has stopped.
    pub final_depth: Vec<f64>,
    pub final_speed: Vec<f64>,
    pub series: Vec<SeriesRow>,
    pub snapshots: Vec<Snapshot>,
    pub budget: Budget,
    pub steps: usize,
    pub simulated_time_s: f64,
    pub stop_reason: StopReason,
    pub max_speed_m_s: f64,
    pub max_depth_m: f64,
    /// Cell updates done (active cells × stages), for throughput figures.
    pub cell_updates: u64,
}

/// Hooks called during a run (progress bars); all no-ops by default.
pub trait Observer {
    fn on_sample(&mut self, _row: &SeriesRow, _t_end_s: f64) {}
}

impl Observer for () {}

/// Extra requests that do not belong to the physics.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Times (s) at which to keep depth and speed fields.
    pub snapshot_times_s: Vec<f64>,
}

/// Runs one simulation.
pub fn run(
    scene: &Scene,
    opts: &RunOptions,
    obs: &mut dyn Observer,
) -> Result<Outcome, SolverError> {
    Sim::new(scene, opts)?.run(obs)
}

struct Stats {
    volume: f64,
    at_rest_volume: f64,
    ke: f64,
    max_speed: f64,
    max_depth: f64,
    front: f64,
    wet: Option<(usize, usize)>,
    bad: Option<(usize, bool, f64)>,
}

struct Sim<'a> {
    sc: &'a Scene,
    opts: &'a RunOptions,
    m: Metric,
    bed: Vec<f64>,
    thr: Vec<f64>,
    a: Fields,
    /// Primitive state of the stage being computed: flowing depth, u, v.
    prim: Fields,
    b: Fields,
    fx: Vec<Flux>,
    fy: Vec<Flux>,
    bbox: Bbox,
    inflow_box: Option<Bbox>,
    peak_depth: Vec<f64>,
    peak_speed: Vec<f64>,
    peak_p: Vec<f64>,
    arrival: Vec<f64>,
    speed: Vec<f64>,
    at_rest: Vec<bool>,
    t: f64,
    dt_next: f64,
    steps: usize,
    outflow: f64,
    cell_updates: u64,
}

impl<'a> Sim<'a> {
    fn new(sc: &'a Scene, opts: &'a RunOptions) -> Result<Self, SolverError> {
        let g = &sc.dem.geom;
        let n = g.len();
        for (name, len) in [
            ("release_depth", sc.release_depth.len()),
            ("erodible_depth", sc.erodible_depth.len()),
        ] {
            if len != n {
                return Err(SolverError::BadScene(format!(
                    "{name} has {len} cells, the DEM {n}"
                )));
            }
        }
        sc.numerics.validate().map_err(SolverError::BadScene)?;
        let m = Metric::new(&sc.dem);
        let bed: Vec<f64> = sc
            .dem
            .data
            .iter()
            .map(|z| if z.is_finite() { *z } else { 0.0 })
            .collect();
        let thr: Vec<f64> = m.cos.iter().map(|c| sc.numerics.h_min_m / c).collect();
        let mut a = Fields::zeros(n);
        for c in 0..n {
            let h = sc.release_depth[c];
            if !(h.is_finite() && h >= 0.0) {
                return Err(SolverError::BadScene(format!(
                    "release depth {h} in cell {c} is not a non-negative number"
                )));
            }
            if h > 0.0 && !m.valid[c] {
                return Err(SolverError::BadScene(format!(
                    "release on a NODATA cell (column {}, row {})",
                    c % g.ncols,
                    c / g.ncols
                )));
            }
            a.h[c] = h / m.cos[c];
        }
        let inflow_box = sc.inflow.as_ref().map(|inf| {
            let mut bx = Bbox {
                i0: usize::MAX,
                i1: 0,
                j0: usize::MAX,
                j1: 0,
            };
            for &(c, _) in &inf.cells {
                let (i, j) = (c % g.ncols, c / g.ncols);
                bx.i0 = bx.i0.min(i);
                bx.i1 = bx.i1.max(i + 1);
                bx.j0 = bx.j0.min(j);
                bx.j1 = bx.j1.max(j + 1);
            }
            bx
        });
        let mut s = Self {
            sc,
            opts,
            bed,
            thr,
            b: Fields::zeros(n),
            prim: Fields::zeros(n),
            fy: vec![Flux::default(); g.ncols * (g.nrows + 1)],
            fx: vec![Flux::default(); (g.ncols + 1) * g.nrows],
            bbox: Bbox {
                i0: 0,
                i1: 0,
                j0: 0,
                j1: 0,
            },
            inflow_box,
            peak_depth: vec![0.0; n],
            peak_speed: vec![0.0; n],
            peak_p: vec![0.0; n],
            arrival: vec![f64::NAN; n],
            speed: vec![0.0; n],
            at_rest: vec![false; n],
            t: 0.0,
            dt_next: f64::INFINITY,
            steps: 0,
            outflow: 0.0,
            cell_updates: 0,
            m,
            a,
        };
        let wet = s.wet_extent_full();
        s.bbox = s.grow_box(wet);
        Ok(s)
    }

    fn wet_extent_full(&self) -> Option<(usize, usize, usize, usize)> {
        let nx = self.m.nx;
        let mut e: Option<(usize, usize, usize, usize)> = None;
        for (c, h) in self.a.h.iter().enumerate() {
            if *h > 0.0 {
                let (i, j) = (c % nx, c / nx);
                e = Some(match e {
                    None => (i, i, j, j),
                    Some((a, b, cc, d)) => (a.min(i), b.max(i), cc.min(j), d.max(j)),
                });
            }
        }
        e
    }

    /// Box of the wet extent plus a margin of 3 cells (mass moves at most one cell per stage),
    /// together with the inflow cells while the inflow lasts.
    fn grow_box(&self, wet: Option<(usize, usize, usize, usize)>) -> Bbox {
        const MARGIN: usize = 3;
        let (nx, ny) = (self.m.nx, self.m.ny);
        let mut bx = match wet {
            Some((i0, i1, j0, j1)) => Bbox {
                i0: i0.saturating_sub(MARGIN),
                i1: (i1 + 1 + MARGIN).min(nx),
                j0: j0.saturating_sub(MARGIN),
                j1: (j1 + 1 + MARGIN).min(ny),
            },
            None => Bbox {
                i0: 0,
                i1: 0,
                j0: 0,
                j1: 0,
            },
        };
        if let (Some(ib), Some(inf)) = (self.inflow_box, self.sc.inflow.as_ref())
            && self.t < inf.duration_s
        {
            let ib = Bbox {
                i0: ib.i0.saturating_sub(MARGIN),
                i1: (ib.i1 + MARGIN).min(nx),
                j0: ib.j0.saturating_sub(MARGIN),
                j1: (ib.j1 + MARGIN).min(ny),
            };
            if bx.is_empty() {
                bx = ib;
            } else {
                bx = Bbox {
                    i0: bx.i0.min(ib.i0),
                    i1: bx.i1.max(ib.i1),
                    j0: bx.j0.min(ib.j0),
                    j1: bx.j1.max(ib.j1),
                };
            }
        }
        bx
    }

    /// Fluxes of `u` into the face arrays; returns (max wave speed, outflow rate m³/s).
    /// Primitive variables of `a` or `b` over the box; cells outside it are dry and keep zeros.
    fn primitives(&mut self, from_b: bool) {
        let u = if from_b { &self.b } else { &self.a };
        let (nx, ny) = (self.m.nx, self.m.ny);
        // Two cells beyond the box too: the face stencils read them, and stale values from an
        // earlier, larger box must not survive there.
        let b0 = self.bbox;
        let bx = Bbox { i0: b0.i0.saturating_sub(2), i1: (b0.i1 + 2).min(nx), j0: b0.j0.saturating_sub(2), j1: (b0.j1 + 2).min(ny) };
        let thr = &self.thr;
        let p = &mut self.prim;
        p.h.par_chunks_mut(nx)
            .zip(p.qx.par_chunks_mut(nx))
            .zip(p.qy.par_chunks_mut(nx))
            .enumerate()
            .skip(bx.j0)
            .take(bx.j1 - bx.j0)
            .for_each(|(j, ((hw, uu), vv))| {
                let r = j * nx + bx.i0..j * nx + bx.i1;
                let s = bx.i0..bx.i1;
                kernel::primitives_row(
                    &u.h[r.clone()],
                    &u.qx[r.clone()],
                    &u.qy[r.clone()],
                    &thr[r],
                    &mut hw[s.clone()],
                    &mut uu[s.clone()],
                    &mut vv[s],
                );
            });
    }

    fn faces(&mut self, from_b: bool) -> (f64, f64) {
        self.primitives(from_b);
        let p = &self.prim;
        let second = self.sc.numerics.order == Order::Second;
        let m = &self.m;
        let bx = self.bbox;
        let nx = m.nx;
        let vx = View { hw: &p.h, un: &p.qx, ut: &p.qy, bed: &self.bed, second_order: second };
        let vy = View { hw: &p.h, un: &p.qy, ut: &p.qx, bed: &self.bed, second_order: second };
        let dx = m.dx;
        let rx: Vec<(f64, f64)> = self
            .fx
            .par_chunks_mut(nx + 1)
            .enumerate()
            .skip(bx.j0)
            .take(bx.j1 - bx.j0)
            .map(|(j, row)| {
                let s = kernel::x_faces_row(m, &vx, j, &bx, row);
                let mut out = 0.0;
                for i in [bx.i0, bx.i1] {
                    let f = j * (nx + 1) + i;
                    out += boundary_outflow(m.fx.kind[f], row[i].m) * dx;
                }
                // Interior NODATA holes: scan the box only when such faces exist in this row.
                (
                    s,
                    out + interior_outflow(
                        &m.fx.kind[j * (nx + 1)..(j + 1) * (nx + 1)],
                        row,
                        bx.i0 + 1,
                        bx.i1,
                    ) * dx,
                )
            })
            .collect();
        let ry: Vec<(f64, f64)> = self
            .fy
            .par_chunks_mut(nx)
            .enumerate()
            .skip(bx.j0)
            .take(bx.j1 - bx.j0 + 1)
            .map(|(j, row)| {
                let s = kernel::y_faces_row(m, &vy, j, &bx, row);
                let kinds = &m.fy.kind[j * nx..(j + 1) * nx];
                let mut out = 0.0;
                for i in bx.i0..bx.i1 {
                    out += boundary_outflow(kinds[i], row[i].m);
                }
                (s, out * dx)
            })
            .collect();
        let smax = rx.iter().chain(ry.iter()).map(|r| r.0).fold(0.0, f64::max);
        let out: f64 = rx.iter().map(|r| r.1).sum::<f64>() + ry.iter().map(|r| r.1).sum::<f64>();
        (smax, out)
    }

    /// Cell update. `stage2 == false`: b = a + dt·L(a). `stage2 == true`: a = ½a + ½(b + dt·L(b)).
    fn update(&mut self, dt: f64, stage2: bool) {
        let m = &self.m;
        let nx = m.nx;
        let bx = self.bbox;
        let second = self.sc.numerics.order == Order::Second;
        let r = dt / m.dx;
        let p = &self.prim;
        let (src, dst) = if stage2 {
            (&self.b, &mut self.a)
        } else {
            (&self.a, &mut self.b)
        };
        let vx = View { hw: &p.h, un: &p.qx, ut: &p.qy, bed: &self.bed, second_order: second };
        let vy = View { hw: &p.h, un: &p.qy, ut: &p.qx, bed: &self.bed, second_order: second };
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
        let (fx, fy) = (&self.fx, &self.fy);
        dst.h
            .par_chunks_mut(nx)
            .zip(dst.qx.par_chunks_mut(nx))
            .zip(dst.qy.par_chunks_mut(nx))
            .enumerate()
            .skip(bx.j0)
            .take(bx.j1 - bx.j0)
            .for_each(|(j, ((hr, qxr), qyr))| {
                for i in bx.i0..bx.i1 {
                    let c = j * nx + i;
                    if !m.valid[c] {
                        continue;
                    }
                    let f = j * (nx + 1) + i;
                    let g = j * nx + i;
                    let (xl, xr) = (fx[f], fx[f + 1]);
                    let (yl, yr) = (fy[g], fy[g + nx]);
                    let hc = p.h[c];
                    let (mut sx, mut sy) = (0.0, 0.0);
                    if hc > 0.0 {
                        let (shx, sex, _, _) = kernel::slopes(&vx, &dxr, c, f, f + 1);
                        let (shy, sey, _, _) = kernel::slopes(&vy, &dyr, c, g, g + nx);
                        sx = -m.kx[c] * hc * (sex - shx);
                        sy = -m.ky[c] * hc * (sey - shy);
                    }
                    let dh = -(xr.m - xl.m + yr.m - yl.m);
                    let dqx = -(xr.ml - xl.mr + yr.t - yl.t) + sx;
                    let dqy = -(xr.t - xl.t + yr.ml - yl.mr) + sy;
                    let (h1, qx1, qy1) =
                        (src.h[c] + r * dh, src.qx[c] + r * dqx, src.qy[c] + r * dqy);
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
            });
        self.cell_updates += bx.cells() as u64;
    }

    fn run(mut self, obs: &mut dyn Observer) -> Result<Outcome, SolverError> {
        let sc = self.sc;
        let num = &sc.numerics;
        let g = &sc.dem.geom;
        let area = g.cell_area();
        let released: f64 = self.a.h.iter().sum::<f64>() * area;
        let mut snaps_due: Vec<f64> = self
            .opts
            .snapshot_times_s
            .iter()
            .copied()
            .filter(|t| *t >= 0.0)
            .collect();
        snaps_due.sort_by(f64::total_cmp);
        snaps_due.reverse();
        let mut snapshots = Vec::new();
        let mut series = Vec::new();
        let mut next_sample = 0.0;
        let mut ke_peak: f64 = 0.0;
        let mut max_speed: f64 = 0.0;
        let mut max_depth: f64 = 0.0;
        let inflow_end = sc.inflow.as_ref().map_or(0.0, |i| i.duration_s);
        let mut st = self.stats(0.0)?;
        let stop_reason;
        loop {
            // Samples and snapshots due at the current time.
            if self.t >= next_sample - 1e-9 {
                let row = self.row(&st, released);
                obs.on_sample(&row, num.t_end_s);
                series.push(row);
                next_sample += num.series_interval_s;
            }
            while snaps_due.last().is_some_and(|ts| self.t >= ts - 1e-9) {
                let ts = snaps_due.pop().unwrap_or(self.t);
                snapshots.push(Snapshot {
                    t_s: ts,
                    depth: self.depth_field(),
                    speed: self.speed.clone(),
                });
            }
            max_speed = max_speed.max(st.max_speed);
            max_depth = max_depth.max(st.max_depth);
            ke_peak = ke_peak.max(st.ke);
            // Stop rules.
            let inflow_left = self.t < inflow_end;
            if self.steps > 0 && !inflow_left {
                if st.wet.is_none() {
                    stop_reason = StopReason::LeftDomain;
                    break;
                }
                let all_rest = st.volume - st.at_rest_volume <= 1e-12 * st.volume.max(1e-300);
                let stopped = match num.stop {
                    StopRule::KineticEnergy => {
                        (ke_peak > 0.0 && st.ke < num.stop_fraction * ke_peak) || all_rest
                    }
                    StopRule::Deposited => all_rest,
                    StopRule::TEnd => false,
                };
                if stopped {
                    stop_reason = if all_rest {
                        StopReason::Deposited
                    } else {
                        StopReason::KineticEnergy
                    };
                    break;
                }
            }
            if self.t >= num.t_end_s - 1e-12 {
                stop_reason = StopReason::TEnd;
                break;
            }
            if st.wet.is_none() && !inflow_left {
                stop_reason = StopReason::LeftDomain;
                break;
            }
            // Step size: CFL from the last step's waves (cells at the first step), clipped to land
            // on sample, snapshot, inflow-end and end times.
            let mut dt = if self.dt_next.is_finite() {
                self.dt_next
            } else {
                self.initial_dt()
            };
            let mut t_next = num.t_end_s.min(next_sample);
            if let Some(ts) = snaps_due.last() {
                t_next = t_next.min(*ts);
            }
            if self.t < inflow_end {
                t_next = t_next.min(inflow_end);
            }
            if self.t + dt > t_next {
                dt = (t_next - self.t).max(1e-12);
            }
            self.step(dt)?;
            st = self.stats(dt)?;
        }
        let depth = self.depth_field();
        let deposited = st.at_rest_volume;
        let budget = Budget {
            released_m3: released,
            inflow_m3: sc.inflow.as_ref().map_or(0.0, |i| i.volume_until(self.t)),
            eroded_m3: 0.0,
            flowing_m3: st.volume - deposited,
            deposited_m3: deposited,
            outflow_m3: self.outflow,
        };
        Ok(Outcome {
            peak_depth: self.peak_depth,
            peak_speed: self.peak_speed,
            peak_pressure_kpa: self.peak_p,
            arrival_s: self.arrival,
            final_depth: depth,
            final_speed: self.speed,
            series,
            snapshots,
            budget,
            steps: self.steps,
            simulated_time_s: self.t,
            stop_reason,
            max_speed_m_s: max_speed,
            max_depth_m: max_depth,
            cell_updates: self.cell_updates,
        })
    }

    fn depth_field(&self) -> Vec<f64> {
        self.a
            .h
            .iter()
            .zip(&self.m.cos)
            .map(|(h, c)| h * c)
            .collect()
    }

    fn initial_dt(&self) -> f64 {
        let mut s: f64 = 0.0;
        for (c, h) in self.a.h.iter().enumerate() {
            if *h > 0.0 {
                let k = self.m.kx[c].max(self.m.ky[c]);
                let v = (self.a.qx[c].powi(2) + self.a.qy[c].powi(2)).sqrt() / h;
                s = s.max(v + 2.0 * (k * h).sqrt());
            }
        }
        if let Some(inf) = &self.sc.inflow {
            let u = inf.unit_discharge_m2_s / inf.depth_m;
            s = s.max(u + 2.0 * (G * inf.depth_m).sqrt());
        }
        if s > 0.0 {
            self.sc.numerics.cfl * self.m.dx / s
        } else {
            0.1
        }
    }

    /// One time step; retried with a smaller step if the waves found exceed the CFL limit.
    fn step(&mut self, mut dt: f64) -> Result<(), SolverError> {
        let cfl = self.sc.numerics.cfl;
        let second = self.sc.numerics.order == Order::Second;
        let dx = self.m.dx;
        loop {
            let (s1, out1) = self.faces(false);
            // Positivity of the 2-D scheme needs s·dt/dx ≤ ½; accept up to that, aim at `cfl`.
            if s1 * dt > 0.5 * dx * (1.0 + 1e-9) {
                dt = cfl * dx / s1;
                continue;
            }
            self.update(dt, false);
            let mut smax = s1;
            if second {
                let (s2, out2) = self.faces(true);
                self.update(dt, true);
                smax = smax.max(s2);
                self.outflow += 0.5 * dt * (out1 + out2);
            } else {
                std::mem::swap(&mut self.a, &mut self.b);
                self.outflow += dt * out1;
            }
            self.dt_next = if smax > 0.0 {
                cfl * dx / smax
            } else {
                f64::INFINITY
            };
            break;
        }
        self.inflow(dt);
        self.friction(dt);
        self.t += dt;
        self.steps += 1;
        Ok(())
    }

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
        }
    }

    /// Backward-Euler friction on the momentum magnitude, direction kept. Friction per unit
    /// horizontal area on the horizontal momentum is g H cosθ μ_b · v/|u_s|.
    fn friction(&mut self, dt: f64) {
        let m = &self.m;
        let nx = m.nx;
        let bx = self.bbox;
        let law = &self.sc.friction;
        let a = &mut self.a;
        a.h.par_chunks_mut(nx)
            .zip(a.qx.par_chunks_mut(nx))
            .zip(a.qy.par_chunks_mut(nx))
            .enumerate()
            .skip(bx.j0)
            .take(bx.j1 - bx.j0)
            .for_each(|(j, ((hr, qxr), qyr))| {
                for i in bx.i0..bx.i1 {
                    let c = j * nx + i;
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
                    let state = BasalState {
                        h: h * cos,
                        speed: ms * rr / h,
                        cos_theta: cos,
                        tan_theta: (m.zx[c].powi(2) + m.zy[c].powi(2)).sqrt(),
                        c1: 0.0,
                    };
                    let mm = law.implicit_momentum(ms, dt * G * h * cos / rr, rr / h, &state);
                    let f = mm / ms;
                    qxr[i] = qx * f;
                    qyr[i] = qy * f;
                }
            });
    }

    /// Peaks, arrival, finiteness and divergence checks, box update; returns integrals.
    fn stats(&mut self, _dt: f64) -> Result<Stats, SolverError> {
        let m = &self.m;
        let nx = m.nx;
        let bx = self.bbox;
        let area = m.dx * m.dx;
        let t = self.t;
        let rho = self.sc.density_kg_m3;
        let front_h = self.sc.front_depth_m;
        let thal = self.sc.thalweg_s.as_deref();
        let a = &self.a;
        let thr = &self.thr;
        let rows: Vec<Stats> = self
            .peak_depth
            .par_chunks_mut(nx)
            .zip(self.peak_speed.par_chunks_mut(nx))
            .zip(self.peak_p.par_chunks_mut(nx))
            .zip(self.arrival.par_chunks_mut(nx))
            .zip(self.speed.par_chunks_mut(nx))
            .zip(self.at_rest.par_chunks_mut(nx))
            .enumerate()
            .skip(bx.j0)
            .take(bx.j1 - bx.j0)
            .map(|(j, (((((pd, ps), pp), ar), sp), rest))| {
                let mut s = Stats {
                    volume: 0.0,
                    at_rest_volume: 0.0,
                    ke: 0.0,
                    max_speed: 0.0,
                    max_depth: 0.0,
                    front: f64::NAN,
                    wet: None,
                    bad: None,
                };
                for i in bx.i0..bx.i1 {
                    let c = j * nx + i;
                    let h = a.h[c];
                    let (qx, qy) = (a.qx[c], a.qy[c]);
                    if !(h.is_finite() && qx.is_finite() && qy.is_finite()) {
                        s.bad.get_or_insert((c, true, 0.0));
                        continue;
                    }
                    if h <= 0.0 {
                        sp[i] = 0.0;
                        continue;
                    }
                    s.wet = Some(match s.wet {
                        None => (i, i),
                        Some((lo, hi)) => (lo.min(i), hi.max(i)),
                    });
                    let depth = h * m.cos[c];
                    let speed = if h >= thr[c] {
                        let v2 = qx * qx + qy * qy;
                        if v2 > 0.0 {
                            v2.sqrt() * m.speed_ratio(c, qx, qy) / h
                        } else {
                            0.0
                        }
                    } else {
                        0.0
                    };
                    sp[i] = speed;
                    s.volume += h * area;
                    let resting = self.steps > 0 && qx == 0.0 && qy == 0.0;
                    rest[i] = resting;
                    if resting {
                        s.at_rest_volume += h * area;
                    }
                    s.ke += 0.5 * h * area * speed * speed;
                    s.max_speed = s.max_speed.max(speed);
                    s.max_depth = s.max_depth.max(depth);
                    if s.bad.is_none() && speed > self.sc.numerics.max_speed_m_s {
                        s.bad = Some((c, false, speed));
                    }
                    pd[i] = pd[i].max(depth);
                    ps[i] = ps[i].max(speed);
                    pp[i] = pp[i].max(rho * speed * speed * 1e-3);
                    if depth > front_h {
                        if ar[i].is_nan() {
                            ar[i] = t;
                        }
                        if let Some(ts) = thal {
                            let sv = ts[c];
                            if sv.is_finite() && !(sv <= s.front) {
                                s.front = sv;
                            }
                        }
                    }
                }
                s
            })
            .collect();
        let mut tot = Stats {
            volume: 0.0,
            at_rest_volume: 0.0,
            ke: 0.0,
            max_speed: 0.0,
            max_depth: 0.0,
            front: f64::NAN,
            wet: None,
            bad: None,
        };
        let mut jext: Option<(usize, usize)> = None;
        for (k, r) in rows.iter().enumerate() {
            let j = bx.j0 + k;
            tot.volume += r.volume;
            tot.at_rest_volume += r.at_rest_volume;
            tot.ke += r.ke;
            tot.max_speed = tot.max_speed.max(r.max_speed);
            tot.max_depth = tot.max_depth.max(r.max_depth);
            if r.front.is_finite() && !(r.front <= tot.front) {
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
                jext = Some(match jext {
                    None => (j, j),
                    Some((a, b)) => (a.min(j), b.max(j)),
                });
            }
        }
        if let Some((c, nonfinite, speed)) = tot.bad {
            let g = &self.sc.dem.geom;
            let (i, j) = (c % nx, c / nx);
            let (x, y) = g.center(i, j);
            return Err(if nonfinite {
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
            });
        }
        let wet4 = match (tot.wet, jext) {
            (Some((i0, i1)), Some((j0, j1))) => Some((i0, i1, j0, j1)),
            _ => None,
        };
        self.bbox = self.grow_box(wet4);
        Ok(tot)
    }

    fn row(&self, st: &Stats, _released: f64) -> SeriesRow {
        SeriesRow {
            t_s: self.t,
            flowing_volume_m3: st.volume - st.at_rest_volume,
            deposited_volume_m3: st.at_rest_volume,
            eroded_volume_m3: 0.0,
            inflow_volume_m3: self
                .sc
                .inflow
                .as_ref()
                .map_or(0.0, |i| i.volume_until(self.t)),
            max_speed_m_s: st.max_speed,
            max_depth_m: st.max_depth,
            front_m: st.front,
        }
    }
}

/// Outflow rate through a boundary face (positive out of the domain), per metre of face.
#[inline]
fn boundary_outflow(kind: u8, m: f64) -> f64 {
    match kind {
        metric::LEFT_INSIDE => m,
        metric::RIGHT_INSIDE => -m,
        _ => 0.0,
    }
}

/// Outflow through boundary faces strictly inside the box of one row (NODATA holes).
fn interior_outflow(kinds: &[u8], row: &[Flux], i0: usize, i1: usize) -> f64 {
    let mut out = 0.0;
    for i in i0..i1 {
        out += boundary_outflow(kinds[i], row[i].m);
    }
    out
}
