//! Setting up a run (`Sim::new`) and its time loop (`Sim::run`): samples and snapshots, the stop
//! rule, the step size, the step (`step.rs`), and the outcome.

use super::curvature::Curvature;
use super::finish::Stats;
use super::kernel::{Bbox, Fields, Flux, SlopeSet};
use super::live::LiveBed;
use super::metric::Metric;
use super::region::Region;
use super::step::RowOut;
use super::{
    Budget, Observer, Outcome, Profile, RunOptions, SeriesRow, Sim, Snapshot, SolverError,
    StopReason, snow,
};
use crate::physics::{BasalState, FrictionLaw, G};
use crate::scene::{Order, Scene, StopRule};

/// Checks that the scene's arrays fit the DEM and its numerics are valid.
fn check_scene(sc: &Scene) -> Result<(), SolverError> {
    let n = sc.dem.geom.len();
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
    for s in &sc.secondary {
        let bad = s
            .cells
            .iter()
            .find(|&&(c, h)| !(c < n && sc.dem.data[c].is_finite() && h.is_finite() && h >= 0.0));
        if let Some((c, h)) = bad {
            return Err(SolverError::BadScene(format!(
                "secondary release {}: thickness {h} m in cell {c}, which is not a DEM cell with terrain",
                s.name
            )));
        }
        if !(s.trigger_depth_m.is_finite() && s.trigger_depth_m >= 0.0) {
            return Err(SolverError::BadScene(format!(
                "secondary release {}: trigger depth {} m",
                s.name, s.trigger_depth_m
            )));
        }
    }
    if let Some(m) = sc.friction.unresolved() {
        return Err(SolverError::BadScene(m));
    }
    sc.numerics
        .validate()
        .map_err(|e| SolverError::BadScene(e.to_string()))
}

/// The released state: H = h/cosθ from the slope-normal release depth, at rest.
fn released_state(sc: &Scene, m: &Metric) -> Result<Fields, SolverError> {
    let g = &sc.dem.geom;
    let n = g.len();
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
        // Zero stays the zero of the allocation: a large grid's pages are touched only where
        // there is a release.
        if h.to_bits() != 0 {
            a.h[c] = h / m.cos[c];
        }
    }
    Ok(a)
}

/// The box around the inflow cells, if the scene has an inflow.
fn inflow_bbox(sc: &Scene) -> Option<Bbox> {
    let ncols = sc.dem.geom.ncols;
    sc.inflow.as_ref().map(|inf| {
        let mut bx = Bbox {
            i0: usize::MAX,
            i1: 0,
            j0: usize::MAX,
            j1: 0,
        };
        for &(c, _) in &inf.cells {
            let (i, j) = (c % ncols, c / ncols);
            bx.i0 = bx.i0.min(i);
            bx.i1 = bx.i1.max(i + 1);
            bx.j0 = bx.j0.min(j);
            bx.j1 = bx.j1.max(j + 1);
        }
        bx
    })
}

/// √g·μ_rest·Δx: the threshold of the static-face rule (`kernel::face_flux`).
fn static_limit(sc: &Scene, dx: f64) -> f64 {
    let rest = BasalState {
        h: 1.0,
        speed: 0.0,
        cos_theta: 1.0,
        tan_theta: 0.0,
        c1: 0.0,
        k_sum: None,
    };
    G.sqrt() * sc.friction.mu_static(&rest) * dx
}

/// What the time loop keeps besides the state: samples, snapshots and running maxima.
struct Record {
    /// Snapshot times still due, latest first.
    snaps_due: Vec<f64>,
    /// The state before a step that reaches the next snapshot time: snapshots are interpolated
    /// between the steps around them, so asking for one never changes a step.
    before_snap: Option<Snapshot>,
    snapshots: Vec<Snapshot>,
    series: Vec<SeriesRow>,
    next_sample: f64,
    ke_peak: f64,
    max_speed: f64,
    max_depth: f64,
}

impl Record {
    fn new(opts: &RunOptions) -> Self {
        let mut snaps_due: Vec<f64> = opts
            .snapshot_times_s
            .iter()
            .copied()
            .filter(|t| *t >= 0.0)
            .collect();
        snaps_due.sort_by(f64::total_cmp);
        snaps_due.dedup();
        snaps_due.reverse();
        Self {
            snaps_due,
            before_snap: None,
            snapshots: Vec::new(),
            series: Vec::new(),
            next_sample: 0.0,
            ke_peak: 0.0,
            max_speed: 0.0,
            max_depth: 0.0,
        }
    }
}

impl<'a> Sim<'a> {
    pub(super) fn new(sc: &'a Scene, opts: &'a RunOptions) -> Result<Self, SolverError> {
        check_scene(sc)?;
        let g = &sc.dem.geom;
        let n = g.len();
        let m = match opts.terrain.as_ref().and_then(|t| t.metric_of(&sc.dem)) {
            Some(m) => std::borrow::Cow::Borrowed(m),
            None => std::borrow::Cow::Owned(Metric::new(&sc.dem)),
        };
        let bed: Vec<f64> = sc
            .dem
            .data
            .iter()
            .map(|z| if z.is_finite() { *z } else { 0.0 })
            .collect();
        let thr: Vec<f64> = m.cos.iter().map(|c| sc.numerics.h_min_m / c).collect();
        let mut a = released_state(sc, &m)?;
        opts.precision.hold(&mut a.h);
        let (nx, ny) = (g.ncols, g.nrows);
        let num = &sc.numerics;
        let curv = num.curvature.then(|| Curvature::new(&sc.dem));
        // Only a bed that can move needs the live metric's state.
        let live = (num.live_metric && (sc.erodes() || sc.deposits()))
            .then(|| LiveBed::new(&sc.dem, &m, num.metric_refresh_fraction));
        let mut s = Self {
            sc,
            opts,
            bed,
            curv,
            live,
            thr,
            res: sc.resistance.as_ref().map(|r| r.coefficient.clone()),
            still: vec![true; n],
            static_limit: static_limit(sc, m.dx),
            b: Fields::zeros(n),
            prim: Fields::zeros(n),
            prim_lo: vec![nx; ny],
            prim_hi: vec![0; ny],
            prim_j: (0, 0),
            sx: SlopeSet::zeros(n),
            sy: SlopeSet::zeros(n),
            fy: Flux::zeros(nx * (ny + 1)),
            fx: Flux::zeros((nx + 1) * ny),
            reg: Region::empty(nx, ny, sc.numerics.order.stages()),
            xrow: vec![RowOut::default(); ny],
            yrow: vec![RowOut::default(); ny + 1],
            srow: (0..ny).map(|_| Stats::empty()).collect(),
            inflow_box: inflow_bbox(sc),
            peak_depth: vec![0.0; n],
            peak_speed: vec![0.0; n],
            peak_p: vec![0.0; n],
            arrival: vec![f64::NAN; n],
            speed: vec![0.0; n],
            t: 0.0,
            dt_next: f64::INFINITY,
            steps: 0,
            outflow: 0.0,
            outflow_edge: 0.0,
            edge_rate: (0.0, 0.0),
            cell_updates: 0,
            snow: snow::SnowState::new(sc, &a.h),
            prof: opts.profile.then(Profile::default),
            team: super::rows::Team::new(rayon::current_num_threads()),
            sec: super::secondary::SecState::new(sc, &m.cos, m.dx * m.dx),
            m,
            a,
        };
        s.initial_region();
        Ok(s)
    }

    /// The time loop: record, stop or step, until a stop rule or the end time.
    pub(super) fn run(mut self, obs: &mut dyn Observer) -> Result<Outcome, SolverError> {
        let t_run = std::time::Instant::now();
        let area = self.sc.dem.geom.cell_area();
        let released: f64 = self.a.h.iter().sum::<f64>() * area;
        let mut rec = Record::new(self.opts);
        self.finish_pass(None, 0.0, 0);
        let mut st = self.reduce_stats()?;
        let stop_reason = loop {
            self.record(&st, &mut rec, obs);
            if let Some(reason) = self.stop_rule(&st, rec.ke_peak, area) {
                break reason;
            }
            let dt = self.next_dt(&rec);
            if rec.snaps_due.last().is_some_and(|ts| *ts <= self.t + dt) {
                rec.before_snap = Some(self.snapshot_now());
            }
            st = self.step(dt)?;
            if self.sec.is_some() && self.trigger_secondary() {
                // New material at rest outside the region: a region around every wet cell
                // (`region.rs`: the same results as the live one), and its statistics.
                self.initial_region();
                self.finish_pass(None, self.t, self.steps);
                st = self.reduce_stats()?;
            }
        };
        Ok(self.outcome(st, rec, released, stop_reason, t_run))
    }

    /// Samples and snapshots due at the current time, and the running maxima.
    fn record(&self, st: &Stats, rec: &mut Record, obs: &mut dyn Observer) {
        if self.t >= rec.next_sample - 1e-9 {
            let row = self.row(st);
            obs.on_sample(&row, self.sc.numerics.end_time_s());
            rec.series.push(row);
            rec.next_sample += self.sc.numerics.series_interval_s;
        }
        // Within 1e-9 s of a time the steps land on (a sample's) is that time's state.
        while rec.snaps_due.last().is_some_and(|ts| self.t >= ts - 1e-9) {
            let ts = rec.snaps_due.pop().unwrap_or(self.t);
            let now = self.snapshot_now();
            rec.snapshots.push(match &rec.before_snap {
                Some(b) if b.t_s < ts && ts < self.t - 1e-9 => {
                    // Linear in time between the states before and after the step.
                    let w = (ts - b.t_s) / (self.t - b.t_s);
                    let lerp = |p: &[f64], q: &[f64]| -> Vec<f64> {
                        p.iter().zip(q).map(|(p, q)| p + w * (q - p)).collect()
                    };
                    Snapshot {
                        t_s: ts,
                        depth: lerp(&b.depth, &now.depth),
                        speed: lerp(&b.speed, &now.speed),
                    }
                }
                _ => Snapshot { t_s: ts, ..now },
            });
        }
        rec.max_speed = rec.max_speed.max(st.max_speed);
        rec.max_depth = rec.max_depth.max(st.max_depth);
        rec.ke_peak = rec.ke_peak.max(st.ke);
    }

    /// The stop rule: why the run ends now, if it does.
    fn stop_rule(&self, st: &Stats, ke_peak: f64, area: f64) -> Option<StopReason> {
        let num = &self.sc.numerics;
        let inflow_end = self.sc.inflow.as_ref().map_or(0.0, |i| i.duration_s);
        let inflow_left = self.t < inflow_end;
        if self.steps > 0 && !inflow_left {
            if st.wet.is_none() {
                // Nothing is left in the flow, whatever the rule: it has all deposited or
                // left the DEM, and further steps could change nothing.
                return Some(self.empty_reason(area));
            }
            let all_rest = st.volume - st.at_rest_volume <= 1e-12 * st.volume.max(1e-300);
            let stopped = match num.stop {
                StopRule::MovingVolume => {
                    all_rest || st.moving_volume < num.stop_moving_fraction * st.volume
                }
                StopRule::KineticEnergy => {
                    (ke_peak > 0.0 && st.ke < num.stop_fraction * ke_peak) || all_rest
                }
                StopRule::Deposited => all_rest,
                StopRule::TEnd | StopRule::Time => false,
            };
            if stopped {
                return Some(if all_rest {
                    StopReason::Deposited
                } else if num.stop == StopRule::MovingVolume {
                    StopReason::AtRest
                } else {
                    StopReason::KineticEnergy
                });
            }
        }
        if self.t >= num.end_time_s() - 1e-12 {
            return Some(if num.stop == StopRule::Time {
                StopReason::Time
            } else {
                StopReason::TEnd
            });
        }
        if self.steps as u64 >= num.max_steps {
            return Some(StopReason::MaxSteps);
        }
        if st.wet.is_none() && !inflow_left {
            return Some(self.empty_reason(area));
        }
        None
    }

    /// The depth and speed fields now.
    fn snapshot_now(&self) -> Snapshot {
        Snapshot {
            t_s: self.t,
            depth: self.depth_field(),
            speed: self.speed.clone(),
        }
    }

    /// Step size: CFL from the last step's waves (cells at the first step), clipped to land on
    /// sample, inflow-end and end times (not on snapshot times: those are interpolated).
    fn next_dt(&self, rec: &Record) -> f64 {
        let num = &self.sc.numerics;
        let inflow_end = self.sc.inflow.as_ref().map_or(0.0, |i| i.duration_s);
        let mut dt = if self.dt_next.is_finite() {
            self.dt_next
        } else {
            self.initial_dt()
        };
        let mut t_next = num.end_time_s().min(rec.next_sample);
        if self.t < inflow_end {
            t_next = t_next.min(inflow_end);
        }
        if self.t + dt > t_next {
            dt = (t_next - self.t).max(1e-12);
        }
        dt
    }

    /// What the run produced, from the final state and statistics.
    fn outcome(
        mut self,
        st: Stats,
        rec: Record,
        released: f64,
        stop_reason: StopReason,
        t_run: std::time::Instant,
    ) -> Outcome {
        let sc = self.sc;
        let num = &sc.numerics;
        let area = sc.dem.geom.cell_area();
        let mut depth = self.depth_field();
        let layer = self.snow.deposit_volume(area);
        let sec = self.sec.take();
        let budget = Budget {
            released_m3: released,
            secondary_released_m3: sec.as_ref().map_or(0.0, |s| s.released_m3),
            inflow_m3: sc.inflow.as_ref().map_or(0.0, |i| i.volume_until(self.t)),
            eroded_m3: self.snow.eroded_volume(area),
            flowing_m3: st.volume - st.at_rest_volume,
            deposited_m3: st.at_rest_volume + layer,
            outflow_m3: self.outflow,
            outflow_edge_m3: self.outflow_edge,
        };
        // The deposit: material at rest plus the deposited layer, slope-normal.
        for (c, d) in depth.iter_mut().enumerate() {
            *d += self.snow.deposit_h.get(c).copied().unwrap_or(0.0) * self.m.cos[c];
        }
        let number_budget = self.snow.number_budget(
            released,
            budget.secondary_released_m3,
            budget.inflow_m3,
            area,
        );
        let secondary = match &sec {
            None => Vec::new(),
            Some(st) => sc
                .secondary
                .iter()
                .enumerate()
                .map(|(k, s)| super::SecondaryOutcome {
                    name: s.name.clone(),
                    volume_m3: st.volume_m3[k],
                    trigger_time_s: st.trigger_s[k],
                })
                .collect(),
        };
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
        Outcome {
            peak_depth: self.peak_depth,
            peak_speed: self.peak_speed,
            peak_pressure_kpa: self.peak_p,
            arrival_s: self.arrival,
            final_depth: depth,
            final_speed: self.speed,
            series: rec.series,
            snapshots: rec.snapshots,
            budget,
            steps: self.steps,
            simulated_time_s: self.t,
            stop_reason,
            max_speed_m_s: rec.max_speed,
            max_depth_m: rec.max_depth,
            cell_updates: self.cell_updates,
            peak_c1: std::mem::take(&mut self.snow.peak_c1),
            final_c1,
            eroded_depth: self.snow.eroded_depth_field(&self.m.cos),
            max_c1: self.snow.max_c1,
            max_c1_time_s: self.snow.max_c1_t,
            max_mean_c1: self.snow.max_mean_c1,
            max_mean_c1_time_s: self.snow.max_mean_c1_t,
            number_budget,
            profile,
            secondary,
            moving_volume_m3: st.moving_volume,
            stop_speed_m_s: sc.stop_speed_m_s(),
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

    /// Slope-normal depth of the material in each cell.
    fn depth_field(&self) -> Vec<f64> {
        self.a
            .h
            .iter()
            .zip(&self.m.cos)
            .map(|(h, c)| h * c)
            .collect()
    }

    /// The first step size, from the release (and inflow) wave speeds.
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

    /// The time-series row of the current state.
    fn row(&self, st: &Stats) -> SeriesRow {
        SeriesRow {
            t_s: self.t,
            flowing_volume_m3: st.volume - st.at_rest_volume,
            deposited_volume_m3: st.at_rest_volume
                + self.snow.deposit_volume(self.m.dx * self.m.dx),
            moving_volume_m3: st.moving_volume,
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
