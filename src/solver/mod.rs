//! The flow solver: one simulation as a pure function from a `Scene` to an `Outcome`. No I/O.
//!
//! Work is done only in the active region: per grid row, the interval of wet cells dilated by
//! three cells in both directions (mass moves at most one cell per stage), plus the inflow cells
//! while the inflow lasts. Each stage of SSP-RK2 (or the single stage of first order) is:
//! 1. primitive variables over the region (zeros outside it);
//! 2. the limited slopes of every cell, once per direction, into arrays;
//! 3. the y-face fluxes (`kernel`);
//! 4. per row, the x-face fluxes and the cell update: flux differences plus the centred
//!    well-balancing source.
//!
//! Then, once per step, the inflow hydrograph and the implicit friction (which can stop a flow
//! but never reverse it), and the statistics (peaks, finiteness, positivity and divergence
//! checks, the next region); without inflow these are fused into the last update pass. Passes
//! run in parallel by rows when there is enough work; every reduction is done in row order, so
//! the results do not depend on the number of threads.

pub mod kernel;
pub mod metric;
mod snow;

use rayon::prelude::*;

use crate::physics::{BasalState, FrictionLaw, G};
use crate::scene::{Order, Scene, StopRule};
use kernel::{Bbox, Dir, Fields, Flux, SlopeSet, Slopes, View};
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
    /// Largest snowball fraction c1 in the flow (0 without flocculation).
    pub max_c1: f64,
    /// Mass-weighted mean c1 of the moving material.
    pub mean_c1: f64,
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
    /// Peak snowball fraction c1 per cell.
    pub peak_c1: Vec<f64>,
    /// Snowball fraction c1 of the material in each cell at the end.
    pub final_c1: Vec<f64>,
    /// Depth eroded from the snow cover per cell (m, slope-normal).
    pub eroded_depth: Vec<f64>,
    pub max_c1: f64,
    /// When the largest c1 occurred (s).
    pub max_c1_time_s: f64,
    /// Number-density budget (fresh-snow-equivalent volumes).
    pub number_budget: NumberBudget,
    /// Where the time went, when `RunOptions::profile` asked for it.
    pub profile: Option<Profile>,
}

/// The number-density budget of Eq. 25 in fresh-snow-equivalent volumes ∫ν dV (m³), ν = n∞/n_b:
/// flowing + deposited − eroded + flocculated = released + inflow − outflow.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct NumberBudget {
    pub released_m3: f64,
    pub inflow_m3: f64,
    pub eroded_m3: f64,
    pub flowing_m3: f64,
    pub deposited_m3: f64,
    /// Lost to snowball formation.
    pub flocculated_m3: f64,
    pub outflow_m3: f64,
}

impl NumberBudget {
    /// |residual| / (released + inflow + eroded); 0 when snowballs are not tracked.
    pub fn rel_error(&self) -> f64 {
        let r = self.flowing_m3 + self.deposited_m3 - self.eroded_m3 + self.flocculated_m3
            - self.released_m3
            - self.inflow_m3
            + self.outflow_m3;
        let src = self.released_m3 + self.inflow_m3 + self.eroded_m3;
        if src > 0.0 { r.abs() / src } else { r.abs() }
    }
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
    /// Time each part of the loop (`Outcome::profile`). Friction and statistics then run as a
    /// pass of their own instead of fused into the last update, so that they can be timed: the
    /// same arithmetic, so the same results.
    pub profile: bool,
}

/// Wall time (s) spent in each part of the time loop, summed over the run (`--profile`).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Profile {
    /// Primitive variables, limited slopes and y-face fluxes (`prepare`), both stages.
    pub primitives_slopes_yfaces_s: f64,
    /// x-face fluxes and the cell update, both stages, rejected steps included.
    pub xfaces_update_s: f64,
    /// Implicit friction.
    pub friction_s: f64,
    /// Peaks, arrival, finiteness and divergence checks, kinetic energy and volumes.
    pub statistics_s: f64,
    /// Number-density transport, flocculation, erosion, deposition and the inflow.
    pub processes_s: f64,
    /// Reductions in row order, the next active region, the still-cell marks.
    pub region_s: f64,
    /// Everything else in `solver::run`: set-up (metric, arrays), samples, snapshots, outputs.
    pub other_s: f64,
    /// Steps retried with a smaller time step after the CFL check.
    pub cfl_retries: usize,
    /// Mean active cells per stage.
    pub mean_active_cells: f64,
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

impl Stats {
    fn empty() -> Self {
        Self {
            volume: 0.0,
            at_rest_volume: 0.0,
            ke: 0.0,
            max_speed: 0.0,
            max_depth: 0.0,
            front: f64::NAN,
            wet: None,
            bad: None,
        }
    }
}

/// A raw pointer into a grid-sized array, for parallel tasks that each write their own rows.
struct Sp<T> {
    ptr: *mut T,
    len: usize,
}

impl<T> Clone for Sp<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Sp<T> {}

// SAFETY: used only to hand disjoint row ranges to the tasks of one parallel pass, while the
// array is not otherwise borrowed.
unsafe impl<T: Send> Send for Sp<T> {}
unsafe impl<T: Send> Sync for Sp<T> {}

impl<T> Sp<T> {
    fn new(v: &mut [T]) -> Self {
        Self {
            ptr: v.as_mut_ptr(),
            len: v.len(),
        }
    }
    /// # Safety
    /// No two live slices may overlap, and the array must outlive them.
    #[allow(clippy::mut_from_ref)]
    #[inline(always)]
    unsafe fn slice(&self, start: usize, len: usize) -> &mut [T] {
        assert!(start + len <= self.len);
        // SAFETY: in bounds (checked); disjointness is the caller's promise.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), len) }
    }
}

/// Below this many active cells a pass runs on the calling thread (rayon's fork-join costs
/// more). Measured on avaKot (5,400 active cells on average): 4,000 runs it 1.3× faster on 2
/// cores than the former 20,000 (docs/speed-accuracy.md).
pub const PAR_MIN_CELLS: usize = 4000;
/// Cells per parallel task, roughly.
const TASK_CELLS: usize = 1500;

/// Runs `f(j)` for rows `j0..j1`, in parallel when there is enough work. Each row's results
/// depend only on the row, never on the split, so any thread count gives the same bits.
fn for_rows<F: Fn(usize) + Sync + Send>(j0: usize, j1: usize, cells: usize, f: F) {
    let n = j1.saturating_sub(j0);
    if n == 0 {
        return;
    }
    if n < 2 || cells < PAR_MIN_CELLS || rayon::current_num_threads() < 2 {
        (j0..j1).for_each(f);
    } else {
        let per_row = cells.div_ceil(n).max(1);
        let min_len = TASK_CELLS.div_ceil(per_row).max(1);
        (j0..j1).into_par_iter().with_min_len(min_len).for_each(f);
    }
}

/// Where work is done: per row an interval of cells [lo, hi) (empty where lo ≥ hi), the wet
/// cells dilated by `MARGIN` in both directions (mass moves at most one cell per stage, the
/// stencils read two more), plus the inflow cells while the inflow lasts.
#[derive(Clone)]
struct Region {
    j0: usize,
    j1: usize,
    lo: Vec<usize>,
    hi: Vec<usize>,
    cells: usize,
    /// Cells whose limited slopes the faces read: the region dilated by one cell.
    hj0: usize,
    hj1: usize,
    hlo: Vec<usize>,
    hhi: Vec<usize>,
    /// y-face rows j0..=j1 (face row j between cell rows j−1 and j): faces `ylo..yhi`.
    ylo: Vec<usize>,
    yhi: Vec<usize>,
}

const MARGIN: usize = 3;

impl Region {
    fn empty(nx: usize, ny: usize) -> Self {
        Self {
            j0: 0,
            j1: 0,
            lo: vec![nx; ny],
            hi: vec![0; ny],
            cells: 0,
            hj0: 0,
            hj1: 0,
            hlo: vec![nx; ny],
            hhi: vec![0; ny],
            ylo: vec![nx; ny + 1],
            yhi: vec![0; ny + 1],
        }
    }

    /// Rebuilds from the wet extent of each row (`wet[j]`: inclusive columns) and an extra box.
    fn rebuild(
        &mut self,
        nx: usize,
        ny: usize,
        wet: impl Iterator<Item = (usize, usize, usize)>,
        extra: Option<Bbox>,
    ) {
        self.lo.iter_mut().for_each(|v| *v = nx);
        self.hi.iter_mut().for_each(|v| *v = 0);
        let (mut j0, mut j1) = (ny, 0);
        let mut add = |s: &mut Self, ja: usize, jb: usize, a: usize, b: usize| {
            for j in ja..jb {
                s.lo[j] = s.lo[j].min(a);
                s.hi[j] = s.hi[j].max(b);
            }
            if ja < jb {
                j0 = j0.min(ja);
                j1 = j1.max(jb);
            }
        };
        for (j, i0, i1) in wet {
            add(
                self,
                j.saturating_sub(MARGIN),
                (j + 1 + MARGIN).min(ny),
                i0.saturating_sub(MARGIN),
                (i1 + 1 + MARGIN).min(nx),
            );
        }
        if let Some(b) = extra
            && !b.is_empty()
        {
            add(self, b.j0, b.j1, b.i0, b.i1);
        }
        if j0 >= j1 {
            (j0, j1) = (0, 0);
        }
        self.j0 = j0;
        self.j1 = j1;
        self.cells = (j0..j1)
            .map(|j| self.hi[j].saturating_sub(self.lo[j]))
            .sum();
        // Halo for the slopes.
        self.hlo.iter_mut().for_each(|v| *v = nx);
        self.hhi.iter_mut().for_each(|v| *v = 0);
        if j0 < j1 {
            self.hj0 = j0.saturating_sub(1);
            self.hj1 = (j1 + 1).min(ny);
            for j in self.hj0..self.hj1 {
                let (mut a, mut b) = (nx, 0);
                for jj in j.saturating_sub(1)..(j + 2).min(ny) {
                    if self.lo[jj] < self.hi[jj] {
                        a = a.min(self.lo[jj]);
                        b = b.max(self.hi[jj]);
                    }
                }
                if a < b {
                    self.hlo[j] = a.saturating_sub(1);
                    self.hhi[j] = (b + 1).min(nx);
                }
            }
        } else {
            self.hj0 = 0;
            self.hj1 = 0;
        }
        self.ylo.iter_mut().for_each(|v| *v = nx);
        self.yhi.iter_mut().for_each(|v| *v = 0);
        for fj in j0..(j1 + 1).min(ny + 1).max(j0) {
            let (mut a, mut b) = (nx, 0);
            for jj in [fj.wrapping_sub(1), fj] {
                if jj < ny && self.lo[jj] < self.hi[jj] {
                    a = a.min(self.lo[jj]);
                    b = b.max(self.hi[jj]);
                }
            }
            self.ylo[fj] = a;
            self.yhi[fj] = b;
        }
    }
}

/// Per-row results of the last pass.
#[derive(Clone, Copy, Default)]
struct RowOut {
    smax: f64,
    out: f64,
}

struct Sim<'a> {
    sc: &'a Scene,
    opts: &'a RunOptions,
    m: Metric,
    bed: Vec<f64>,
    thr: Vec<f64>,
    /// √g·μ_rest·Δx for the static-face rule of `kernel::face_flux`.
    static_limit: f64,
    /// Cells without momentum at the start of the step.
    still: Vec<bool>,
    a: Fields,
    /// Primitive state of the stage being computed: flowing depth, u, v.
    prim: Fields,
    /// Rows/intervals where `prim` was last written (outside them it is zero).
    prim_lo: Vec<usize>,
    prim_hi: Vec<usize>,
    prim_j: (usize, usize),
    sx: SlopeSet,
    sy: SlopeSet,
    b: Fields,
    fx: Vec<Flux>,
    fy: Vec<Flux>,
    reg: Region,
    xrow: Vec<RowOut>,
    yrow: Vec<RowOut>,
    srow: Vec<Stats>,
    inflow_box: Option<Bbox>,
    peak_depth: Vec<f64>,
    peak_speed: Vec<f64>,
    peak_p: Vec<f64>,
    arrival: Vec<f64>,
    speed: Vec<f64>,
    t: f64,
    dt_next: f64,
    steps: usize,
    outflow: f64,
    cell_updates: u64,
    /// Snowballs, erosion and deposition (`snow.rs`).
    snow: snow::SnowState,
    /// Timings, with `RunOptions::profile`.
    prof: Option<Profile>,
}

/// Everything the friction + statistics of one row need (read-only).
struct RowCtx<'a> {
    m: &'a Metric,
    law: &'a crate::physics::Friction,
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
}

/// Output arrays of the statistics pass.
#[derive(Clone, Copy)]
struct StatPtrs {
    pd: Sp<f64>,
    ps: Sp<f64>,
    pp: Sp<f64>,
    ar: Sp<f64>,
    sp: Sp<f64>,
    rows: Sp<Stats>,
}

/// Backward-Euler friction on the momentum magnitude of cells `lo..hi` of a row, direction
/// kept. Friction per unit horizontal area on the horizontal momentum is g H cosθ μ_b · v/|u_s|.
#[allow(clippy::too_many_arguments)]
#[inline]
fn friction_row(
    cx: &RowCtx,
    dt: f64,
    row0: usize,
    lo: usize,
    hi: usize,
    hr: &[f64],
    qxr: &mut [f64],
    qyr: &mut [f64],
) {
    let m = cx.m;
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
        let state = BasalState {
            h: h * cos,
            speed: ms * rr / h,
            cos_theta: cos,
            tan_theta: m.tan[c],
            c1: cx.n.map_or(0.0, |n| {
                crate::physics::granular::c1_of_nu(n[c] / h, cx.cs0, cx.d_ratio)
            }),
        };
        let mm = cx
            .law
            .implicit_momentum(ms, dt * G * h * cos / rr, rr / h, &state);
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

/// Peaks, arrival, finiteness and divergence checks of cells `lo..hi` of row j.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
#[inline]
fn stats_row(
    cx: &RowCtx,
    o: &StatPtrs,
    j: usize,
    lo: usize,
    hi: usize,
    hr: &[f64],
    qxr: &[f64],
    qyr: &[f64],
) {
    let m = cx.m;
    let nx = m.nx;
    let row0 = j * nx;
    // SAFETY: row j belongs to this task only.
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
    if lo >= hi {
        *out = s;
        return;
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
        s.wet = Some(match s.wet {
            None => (i, i),
            Some((lo, hi)) => (lo.min(i), hi.max(i)),
        });
        let depth = h * m.cos[c];
        let speed = sp[i];
        s.volume += h * area;
        let resting = cx.steps > 0 && qx == 0.0 && qy == 0.0;
        if resting {
            s.at_rest_volume += h * area;
        }
        s.ke += 0.5 * h * area * speed * speed;
        s.max_speed = s.max_speed.max(speed);
        s.max_depth = s.max_depth.max(depth);
        if s.bad.is_none() && speed > cx.max_speed {
            s.bad = Some((c, false, speed));
        }
        pd[i] = pd[i].max(depth);
        ps[i] = ps[i].max(speed);
        pp[i] = pp[i].max(cx.rho * speed * speed * 1e-3);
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
    *out = s;
}

fn row_ctx<'b>(
    m: &'b Metric,
    sc: &'b Scene,
    thr: &'b [f64],
    t: f64,
    steps: usize,
    n: Option<&'b [f64]>,
) -> RowCtx<'b> {
    let (cs0, d_ratio) = match &sc.friction {
        crate::physics::Friction::Granular(g) => (g.law.cs0(), g.law.d_ratio()),
        _ => (0.0, 0.0),
    };
    RowCtx {
        n,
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
        sc.numerics
            .validate()
            .map_err(|e| SolverError::BadScene(e.to_string()))?;
        let m = Metric::new(&sc.dem);
        let m_dx = m.dx;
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
        let (nx, ny) = (g.ncols, g.nrows);
        let mut s = Self {
            sc,
            opts,
            bed,
            thr,
            still: vec![true; n],
            static_limit: {
                let rest = BasalState {
                    h: 1.0,
                    speed: 0.0,
                    cos_theta: 1.0,
                    tan_theta: 0.0,
                    c1: 0.0,
                };
                G.sqrt() * sc.friction.mu_static(&rest) * m_dx
            },
            b: Fields::zeros(n),
            prim: Fields::zeros(n),
            prim_lo: vec![nx; ny],
            prim_hi: vec![0; ny],
            prim_j: (0, 0),
            sx: SlopeSet::zeros(n),
            sy: SlopeSet::zeros(n),
            fy: vec![Flux::default(); nx * (ny + 1)],
            fx: vec![Flux::default(); (nx + 1) * ny],
            reg: Region::empty(nx, ny),
            xrow: vec![RowOut::default(); ny],
            yrow: vec![RowOut::default(); ny + 1],
            srow: (0..ny).map(|_| Stats::empty()).collect(),
            inflow_box,
            peak_depth: vec![0.0; n],
            peak_speed: vec![0.0; n],
            peak_p: vec![0.0; n],
            arrival: vec![f64::NAN; n],
            speed: vec![0.0; n],
            t: 0.0,
            dt_next: f64::INFINITY,
            steps: 0,
            outflow: 0.0,
            cell_updates: 0,
            snow: snow::SnowState::new(sc, &a.h),
            prof: opts.profile.then(Profile::default),
            m,
            a,
        };
        let mut wet = Vec::new();
        for j in 0..ny {
            let row = &s.a.h[j * nx..(j + 1) * nx];
            let first = row.iter().position(|h| *h > 0.0);
            let last = row.iter().rposition(|h| *h > 0.0);
            if let (Some(i0), Some(i1)) = (first, last) {
                wet.push((j, i0, i1));
            }
        }
        // The initial box as before: wet rows only, dilated, plus the inflow.
        let extra = s.inflow_extra();
        let mut reg = std::mem::replace(&mut s.reg, Region::empty(0, 0));
        reg.rebuild(nx, ny, wet.into_iter(), extra);
        s.reg = reg;
        Ok(s)
    }

    /// The inflow cells with the margin, while the inflow lasts.
    fn inflow_extra(&self) -> Option<Bbox> {
        let (nx, ny) = (self.m.nx, self.m.ny);
        match (self.inflow_box, self.sc.inflow.as_ref()) {
            (Some(ib), Some(inf)) if self.t < inf.duration_s => Some(Bbox {
                i0: ib.i0.saturating_sub(MARGIN),
                i1: (ib.i1 + MARGIN).min(nx),
                j0: ib.j0.saturating_sub(MARGIN),
                j1: (ib.j1 + MARGIN).min(ny),
            }),
            _ => None,
        }
    }

    /// Primitive variables of `a` or `b` over the region, their limited slopes over the halo,
    /// and the y-face fluxes; returns the y-faces' (max wave speed, outflow rate m³/s).
    fn prepare(&mut self, from_b: bool) -> (f64, f64) {
        let second = self.sc.numerics.order == Order::Second;
        let nx = self.m.nx;
        let reg = &self.reg;
        // 1. Primitives; zero what an earlier, larger region left outside this one.
        {
            let u = if from_b { &self.b } else { &self.a };
            let thr = &self.thr;
            let (ph, pu, pv) = (
                Sp::new(&mut self.prim.h),
                Sp::new(&mut self.prim.qx),
                Sp::new(&mut self.prim.qy),
            );
            let (plo, phi) = (&self.prim_lo, &self.prim_hi);
            let ja = reg.j0.min(self.prim_j.0);
            let jb = reg.j1.max(self.prim_j.1);
            let ja = if reg.j0 >= reg.j1 { self.prim_j.0 } else { ja };
            let jb = if reg.j0 >= reg.j1 { self.prim_j.1 } else { jb };
            let ja = if self.prim_j.0 >= self.prim_j.1 {
                reg.j0
            } else {
                ja
            };
            let jb = if self.prim_j.0 >= self.prim_j.1 {
                reg.j1
            } else {
                jb
            };
            for_rows(ja, jb, reg.cells, |j| {
                let r0 = j * nx;
                // SAFETY: row j is this task's.
                let (hw, uu, vv) =
                    unsafe { (ph.slice(r0, nx), pu.slice(r0, nx), pv.slice(r0, nx)) };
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
        let p = &self.prim;
        let m = &self.m;
        let vx = View {
            hw: &p.h,
            un: &p.qx,
            ut: &p.qy,
            bed: &self.bed,
            second_order: second,
            static_limit: self.static_limit,
            still: &self.still,
        };
        let vy = View {
            hw: &p.h,
            un: &p.qy,
            ut: &p.qx,
            bed: &self.bed,
            second_order: second,
            static_limit: self.static_limit,
            still: &self.still,
        };
        // 2. Limited slopes, once per cell and direction.
        {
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
            for_rows(reg.hj0, reg.hj1, reg.cells, |j| {
                let (lo, hi) = (reg.hlo[j], reg.hhi[j]);
                if lo >= hi {
                    return;
                }
                let r0 = j * nx;
                // SAFETY: row j is this task's.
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
        // 3. y-faces.
        let sly = Slopes {
            h: &self.sy.h,
            e: &self.sy.e,
            u: &self.sy.u,
            t: &self.sy.t,
            second_order: second,
        };
        let fj1 = if reg.j0 < reg.j1 { reg.j1 + 1 } else { reg.j0 };
        {
            let fyp = Sp::new(&mut self.fy);
            let yr = Sp::new(&mut self.yrow);
            for_rows(reg.j0, fj1, reg.cells, |fj| {
                let (lo, hi) = (reg.ylo[fj], reg.yhi[fj]);
                // SAFETY: face row fj is this task's.
                let (row, ro) = unsafe { (fyp.slice(fj * nx, nx), &mut yr.slice(fj, 1)[0]) };
                *ro = if lo < hi {
                    let (smax, out) =
                        kernel::faces_row(m, &vy, &sly, kernel::Axis::Y, fj, lo..hi, row);
                    RowOut { smax, out }
                } else {
                    RowOut::default()
                };
            });
        }
        let dx = m.dx;
        let mut smax: f64 = 0.0;
        let mut out = 0.0;
        for r in &self.yrow[reg.j0..fj1] {
            smax = smax.max(r.smax);
            out += r.out;
        }
        (smax, out * dx)
    }

    /// x-faces and the cell update. `stage2 == false`: b = a + dt·L(a). `stage2 == true`:
    /// a = ½a + ½(b + dt·L(b)). With `finish`, friction and statistics follow on each row
    /// (the caller guarantees no inflow comes between). Returns the x-faces' (max wave speed,
    /// outflow rate m³/s).
    fn update(&mut self, dt: f64, stage2: bool, finish: Option<(f64, usize)>) -> (f64, f64) {
        let second = self.sc.numerics.order == Order::Second;
        let nx = self.m.nx;
        let r = dt / self.m.dx;
        let sc = self.sc;
        let stp = self.stat_ptrs();
        let ctx = finish.map(|(t, steps)| row_ctx(&self.m, sc, &self.thr, t, steps, None));
        let m = &self.m;
        let reg = &self.reg;
        let p = &self.prim;
        let (src, dst) = if stage2 {
            (&self.b, &mut self.a)
        } else {
            (&self.a, &mut self.b)
        };
        let vx = View {
            hw: &p.h,
            un: &p.qx,
            ut: &p.qy,
            bed: &self.bed,
            second_order: second,
            static_limit: self.static_limit,
            still: &self.still,
        };
        let slx = Slopes {
            h: &self.sx.h,
            e: &self.sx.e,
            u: &self.sx.u,
            t: &self.sx.t,
            second_order: second,
        };
        let (sx, sy) = (&self.sx, &self.sy);
        let fy = &self.fy;
        let fxp = Sp::new(&mut self.fx);
        let xr = Sp::new(&mut self.xrow);
        let (dh, dqx, dqy) = (
            Sp::new(&mut dst.h),
            Sp::new(&mut dst.qx),
            Sp::new(&mut dst.qy),
        );
        let valid = &m.valid;
        for_rows(reg.j0, reg.j1, reg.cells, |j| {
            let (lo, hi) = (reg.lo[j], reg.hi[j]);
            // SAFETY: row j (cells, x-faces, row outputs) is this task's.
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
                    stats_row(cx, &stp, j, lo, hi, hr, qxr, qyr);
                }
                return;
            }
            let (smax, out) = kernel::faces_row(m, &vx, &slx, kernel::Axis::X, j, lo..hi + 1, frow);
            *ro = RowOut { smax, out };
            let row0 = j * nx;
            let frow = &frow[..];
            let fyl = &fy[j * nx..(j + 1) * nx];
            let fyr = &fy[(j + 1) * nx..(j + 2) * nx];
            let ph = &p.h[row0..row0 + nx];
            let (kx, ky) = (&m.kx[row0..row0 + nx], &m.ky[row0..row0 + nx]);
            let (shx, sex) = (&sx.h[row0..row0 + nx], &sx.e[row0..row0 + nx]);
            let (shy, sey) = (&sy.h[row0..row0 + nx], &sy.e[row0..row0 + nx]);
            let (sh, sqx, sqy) = (
                &src.h[row0..row0 + nx],
                &src.qx[row0..row0 + nx],
                &src.qy[row0..row0 + nx],
            );
            let vrow = &valid[row0..row0 + nx];
            for i in lo..hi {
                if !vrow[i] {
                    continue;
                }
                let (xl, xr) = (frow[i], frow[i + 1]);
                let (yl, yr) = (fyl[i], fyr[i]);
                let hc = ph[i];
                let (mut sxs, mut sys) = (0.0, 0.0);
                if hc > 0.0 {
                    // First order never writes σ_H (zero): skip reading it.
                    let (shxi, shyi) = if second { (shx[i], shy[i]) } else { (0.0, 0.0) };
                    sxs = -kx[i] * hc * (sex[i] - shxi);
                    sys = -ky[i] * hc * (sey[i] - shyi);
                }
                let dh = -(xr.m - xl.m + yr.m - yl.m);
                let dqx = -(xr.ml - xl.mr + yr.t - yl.t) + sxs;
                let dqy = -(xr.t - xl.t + yr.ml - yl.mr) + sys;
                let (h1, qx1, qy1) = (sh[i] + r * dh, sqx[i] + r * dqx, sqy[i] + r * dqy);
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
            if let Some(cx) = &ctx {
                friction_row(cx, dt, row0, lo, hi, hr, qxr, qyr);
                stats_row(cx, &stp, j, lo, hi, hr, qxr, qyr);
            }
        });
        self.cell_updates += reg.cells as u64;
        let mut smax: f64 = 0.0;
        let mut out = 0.0;
        for rr in &self.xrow[reg.j0..reg.j1] {
            smax = smax.max(rr.smax);
            out += rr.out;
        }
        (smax, out * self.m.dx)
    }

    /// Friction (when `dt` is given) and statistics of `a` over the region, as a separate pass.
    fn finish_pass(&mut self, dt: Option<f64>, t: f64, steps: usize) {
        self.finish_pass_with(dt, true, t, steps)
    }

    /// Friction (when `dt` is given) and, when `stats`, the statistics, as a separate pass.
    fn finish_pass_with(&mut self, dt: Option<f64>, stats: bool, t: f64, steps: usize) {
        let stp = self.stat_ptrs();
        let nx = self.m.nx;
        let n = if self.snow.n_on {
            Some(&self.snow.na[..])
        } else {
            None
        };
        let ctx = row_ctx(&self.m, self.sc, &self.thr, t, steps, n);
        let reg = &self.reg;
        let (ah, aqx, aqy) = (
            Sp::new(&mut self.a.h),
            Sp::new(&mut self.a.qx),
            Sp::new(&mut self.a.qy),
        );
        for_rows(reg.j0, reg.j1, reg.cells, |j| {
            let (lo, hi) = (reg.lo[j], reg.hi[j]);
            // SAFETY: row j is this task's.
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
                stats_row(&ctx, &stp, j, lo, hi, hr, qxr, qyr);
            }
        });
    }

    /// Reduces the row statistics in row order, checks them, and moves the region.
    fn reduce_stats(&mut self) -> Result<Stats, SolverError> {
        let nx = self.m.nx;
        let t = self.t;
        let (j0, j1) = (self.reg.j0, self.reg.j1);
        let mut tot = Stats::empty();
        let mut jext: Option<(usize, usize)> = None;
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
        let _ = jext;
        let extra = self.inflow_extra();
        let (nx, ny) = (self.m.nx, self.m.ny);
        let srow = &self.srow;
        let wet = (j0..j1).filter_map(|j| srow[j].wet.map(|(a, b)| (j, a, b)));
        self.reg.rebuild(nx, ny, wet, extra);
        Ok(tot)
    }

    fn run(mut self, obs: &mut dyn Observer) -> Result<Outcome, SolverError> {
        let t_run = std::time::Instant::now();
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
        self.finish_pass(None, 0.0, 0);
        let mut st = self.reduce_stats()?;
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
                    // Nothing is left in the flow, whatever the rule: it has all deposited or
                    // left the DEM, and further steps could change nothing.
                    stop_reason = self.empty_reason(area);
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
                stop_reason = self.empty_reason(area);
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
            st = self.step(dt)?;
        }
        let mut depth = self.depth_field();
        let layer = self.snow.deposit_volume(area);
        let budget = Budget {
            released_m3: released,
            inflow_m3: sc.inflow.as_ref().map_or(0.0, |i| i.volume_until(self.t)),
            eroded_m3: self.snow.eroded_volume(area),
            flowing_m3: st.volume - st.at_rest_volume,
            deposited_m3: st.at_rest_volume + layer,
            outflow_m3: self.outflow,
        };
        // The deposit: material at rest plus the deposited layer, slope-normal.
        for (c, d) in depth.iter_mut().enumerate() {
            *d += self.snow.deposit_h.get(c).copied().unwrap_or(0.0) * self.m.cos[c];
        }
        let number_budget = self.snow.number_budget(released, budget.inflow_m3, area);
        let final_c1 = self.snow.c1_field(&self.a.h);
        let stages = self.steps.max(1) * if num.order == Order::Second { 2 } else { 1 };
        let profile = self.prof.take().map(|mut p| {
            let parts = p.primitives_slopes_yfaces_s
                + p.xfaces_update_s
                + p.friction_s
                + p.statistics_s
                + p.processes_s
                + p.region_s;
            p.other_s = (t_run.elapsed().as_secs_f64() - parts).max(0.0);
            p.mean_active_cells = self.cell_updates as f64 / stages as f64;
            p
        });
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
            peak_c1: std::mem::take(&mut self.snow.peak_c1),
            final_c1,
            eroded_depth: self.snow.eroded_depth_field(&self.m.cos),
            max_c1: self.snow.max_c1,
            max_c1_time_s: self.snow.max_c1_t,
            number_budget,
            profile,
        })
    }

    /// Raw row access to the arrays the statistics pass writes.
    fn stat_ptrs(&mut self) -> StatPtrs {
        StatPtrs {
            pd: Sp::new(&mut self.peak_depth),
            ps: Sp::new(&mut self.peak_speed),
            pp: Sp::new(&mut self.peak_p),
            ar: Sp::new(&mut self.arrival),
            sp: Sp::new(&mut self.speed),
            rows: Sp::new(&mut self.srow),
        }
    }

    /// Why a run with no material left in the flow ended: deposited, unless most of it left.
    fn empty_reason(&self, area: f64) -> StopReason {
        if self.outflow > self.snow.deposit_volume(area) {
            StopReason::LeftDomain
        } else {
            StopReason::Deposited
        }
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

    /// One time step (retried with a smaller step if the waves found exceed the CFL limit),
    /// then inflow, friction and the statistics.
    /// Cells without momentum at the start of the step, over the cells the faces read (the
    /// region dilated by one): the static-face rule of `kernel::face_flux` asks for both stages.
    fn mark_still(&mut self) {
        let nx = self.m.nx;
        let reg = &self.reg;
        for j in reg.hj0..reg.hj1 {
            let r = j * nx + reg.hlo[j]..j * nx + reg.hhi[j];
            for ((st, qx), qy) in self.still[r.clone()]
                .iter_mut()
                .zip(&self.a.qx[r.clone()])
                .zip(&self.a.qy[r])
            {
                *st = *qx == 0.0 && *qy == 0.0;
            }
        }
    }

    /// The start of a timed part, with `--profile`.
    fn tick(&self) -> Option<std::time::Instant> {
        self.prof.as_ref().map(|_| std::time::Instant::now())
    }

    /// Adds the time since `t0` to the part `slot` picks.
    fn tock(&mut self, t0: Option<std::time::Instant>, slot: fn(&mut Profile) -> &mut f64) {
        if let (Some(p), Some(t0)) = (self.prof.as_mut(), t0) {
            *slot(p) += t0.elapsed().as_secs_f64();
        }
    }

    fn step(&mut self, mut dt: f64) -> Result<Stats, SolverError> {
        let cfl = self.sc.numerics.cfl;
        let second = self.sc.numerics.order == Order::Second;
        let dx = self.m.dx;
        let t0 = self.tick();
        self.mark_still();
        self.tock(t0, |p| &mut p.region_s);
        let t0 = self.tick();
        let (sy1, oy1) = self.prepare(false);
        self.tock(t0, |p| &mut p.primitives_slopes_yfaces_s);
        let mut fused = false;
        let t0 = self.tick();
        let (s1, out1) = loop {
            let (sx1, ox1) = self.update(dt, false, None);
            let s1 = sx1.max(sy1);
            // Positivity of the 2-D scheme needs s·dt/dx ≤ ½; accept up to that, aim at `cfl`.
            if s1 * dt > 0.5 * dx * (1.0 + 1e-9) {
                dt = cfl * dx / s1;
                if let Some(p) = self.prof.as_mut() {
                    p.cfl_retries += 1;
                }
                continue;
            }
            break (s1, ox1 + oy1);
        };
        self.tock(t0, |p| &mut p.xfaces_update_s);
        let inflow_active = self
            .sc
            .inflow
            .as_ref()
            .is_some_and(|inf| inf.duration_s.min(self.t + dt) - self.t > 0.0);
        let mut smax = s1;
        let procs = self.snow.active;
        let w1 = if second { 0.5 * dt } else { dt };
        if self.snow.n_on {
            let t0 = self.tick();
            self.transport_number(dt, false, w1);
            self.tock(t0, |p| &mut p.processes_s);
        }
        if second {
            let t0 = self.tick();
            let (sy2, oy2) = self.prepare(true);
            self.tock(t0, |p| &mut p.primitives_slopes_yfaces_s);
            let finish = (!inflow_active && !procs && self.prof.is_none())
                .then_some((self.t + dt, self.steps + 1));
            fused = finish.is_some();
            let t0 = self.tick();
            let (sx2, ox2) = self.update(dt, true, finish);
            self.tock(t0, |p| &mut p.xfaces_update_s);
            if self.snow.n_on {
                let t0 = self.tick();
                self.transport_number(dt, true, 0.5 * dt);
                self.tock(t0, |p| &mut p.processes_s);
            }
            smax = smax.max(sx2.max(sy2));
            self.outflow += 0.5 * dt * (out1 + (ox2 + oy2));
        } else {
            std::mem::swap(&mut self.a, &mut self.b);
            if self.snow.n_on {
                std::mem::swap(&mut self.snow.na, &mut self.snow.nb);
            }
            self.outflow += dt * out1;
        }
        self.dt_next = if smax > 0.0 {
            cfl * dx / smax
        } else {
            f64::INFINITY
        };
        if !fused {
            let t0 = self.tick();
            self.inflow(dt);
            self.tock(t0, |p| &mut p.processes_s);
            let (t_after, steps_after) = (self.t + dt, self.steps + 1);
            if procs || self.prof.is_some() {
                // Friction of every row, [the processes,] then the statistics: per row the same
                // operations in the same order as the fused pass.
                let t0 = self.tick();
                self.finish_pass_with(Some(dt), false, t_after, steps_after);
                self.tock(t0, |p| &mut p.friction_s);
                if procs {
                    let t0 = self.tick();
                    self.processes(dt);
                    self.tock(t0, |p| &mut p.processes_s);
                }
                let t0 = self.tick();
                self.finish_pass_with(None, true, t_after, steps_after);
                self.tock(t0, |p| &mut p.statistics_s);
            } else {
                self.finish_pass(Some(dt), t_after, steps_after);
            }
        }
        self.t += dt;
        self.steps += 1;
        let t0 = self.tick();
        let st = self.reduce_stats();
        self.tock(t0, |p| &mut p.region_s);
        st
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
            if self.snow.n_on {
                // Inflow is fresh snow: ν = 1.
                self.snow.na[c] += dh;
            }
        }
    }

    fn row(&self, st: &Stats, _released: f64) -> SeriesRow {
        SeriesRow {
            t_s: self.t,
            flowing_volume_m3: st.volume - st.at_rest_volume,
            deposited_volume_m3: st.at_rest_volume
                + self.snow.deposit_volume(self.m.dx * self.m.dx),
            eroded_volume_m3: self.snow.eroded_volume(self.m.dx * self.m.dx),
            max_c1: self.snow.cur_max_c1,
            mean_c1: self.snow.cur_mean_c1,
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
