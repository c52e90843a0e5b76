//! The live metric (`numerics.live_metric`): erosion and deposition move the bed (`snow.rs`);
//! where a cell's bed has moved from the elevation its metric was computed from by more than
//! `numerics.metric_refresh_fraction` of its relief, the metric is recomputed from the moved
//! bed around it, once per step after the processes.
//!
//! A cell's relief is the drop across it along the fall line at its last refresh, Δx·tanθ,
//! floored at Δx·tan 1° so that flat ground has one: the fraction is then the relative change
//! of the slope that one cell's move can make. What is refreshed, for the cell's 3×3 block (the
//! reach of the central differences): cos θ, ∇z, tan θ, the cell and face pressure
//! coefficients and the face bed stretch (`Metric::refresh_around`), the flow threshold
//! h_min / cos θ and the curvature's second differences when `numerics.curvature` is on; the
//! moved cell's relief is measured anew. The bed the fluxes see (`Sim::bed`) is always the moved one; only the metric
//! lags it, by less than the fraction. A scene whose bed cannot move allocates nothing here.

use super::Sim;
use super::metric::Metric;
use crate::terrain::Raster;

/// tan 1°: the smallest slope a cell's relief is measured with.
const RELIEF_TAN_FLOOR: f64 = 0.017_455_064_928_217_585;

/// The bed the metric was computed from, and which cells have moved past their tolerance.
pub(super) struct LiveBed {
    /// Elevations of the metric's bed; NaN outside the domain, as the DEM.
    dem: Raster<f64>,
    fraction: f64,
    /// Tolerance of each cell (m): fraction × relief.
    tol: Vec<f64>,
    /// Cells past their tolerance since the last refresh, in the order found.
    dirty: Vec<usize>,
    flagged: Vec<bool>,
    /// Cells refreshed over the run.
    pub(super) refreshed: usize,
}

impl LiveBed {
    pub(super) fn new(dem: &Raster<f64>, m: &Metric, fraction: f64) -> Self {
        let tol = m
            .tan
            .iter()
            .map(|t| fraction * m.dx * t.max(RELIEF_TAN_FLOOR))
            .collect();
        Self {
            dem: dem.clone(),
            fraction,
            tol,
            dirty: Vec::new(),
            flagged: vec![false; m.valid.len()],
            refreshed: 0,
        }
    }

    /// The bed of cell c is now `z`: flags it when it has left its tolerance.
    #[inline]
    pub(super) fn moved(&mut self, c: usize, z: f64) {
        if !self.flagged[c] && (z - self.dem.data[c]).abs() > self.tol[c] {
            self.flagged[c] = true;
            self.dirty.push(c);
        }
    }
}

impl Sim<'_> {
    /// Recomputes the metric around every cell flagged since the last call (in the order
    /// found, so the result does not depend on the thread count).
    pub(super) fn refresh_metric(&mut self) {
        let Some(lb) = self.live.as_mut() else {
            return;
        };
        if lb.dirty.is_empty() {
            return;
        }
        for &c in &lb.dirty {
            lb.dem.data[c] = self.bed[c];
        }
        let nx = self.m.nx;
        let h_min = self.sc.numerics.h_min_m;
        for &c in &lb.dirty {
            let (ir, jr) = self.m.to_mut().refresh_around(&lb.dem, c % nx, c / nx);
            for j in jr {
                for i in ir.clone() {
                    let b = j * nx + i;
                    self.thr[b] = h_min / self.m.cos[b];
                    if let Some(k) = self.curv.as_mut() {
                        k.set(&lb.dem, i, j);
                    }
                }
            }
        }
        // A cell's tolerance is its relief when its own elevation was last taken: a neighbour
        // keeps its own (its bed is still within it).
        for &c in &lb.dirty {
            lb.tol[c] = lb.fraction * self.m.dx * self.m.tan[c].max(RELIEF_TAN_FLOOR);
            lb.flagged[c] = false;
        }
        lb.refreshed += lb.dirty.len();
        lb.dirty.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::Friction;
    use crate::physics::granular::GranularParams;
    use crate::scene::Order;
    use crate::solver::RunOptions;
    use crate::solver::curvature::Curvature;
    use crate::terrain::GridGeom;
    use crate::verify::scene_on;

    /// A 5 m granular block released on a 35° slope onto 1.5 m of erodible snow, running out on
    /// a 5° reach where it deposits: after 150 steps of the live metric, the refreshed cells
    /// must leave the solver's metric exactly the one computed from scratch on the metric's bed
    /// (the refresh reaches every cell and face that depends on a moved cell), the flow
    /// thresholds must follow cos θ, the curvature the moved bed, and no cell's bed may lie further from the metric's than
    /// its tolerance. With the live metric off, the metric stays that of the initial DEM.
    #[test]
    fn refreshed_metric_is_the_metric_of_the_moved_bed() {
        let (nx, ny, dx) = (60, 8, 5.0);
        let geom = GridGeom::new(nx, ny, 0.0, 0.0, dx);
        let (t35, t5) = (35f64.to_radians().tan(), 5f64.to_radians().tan());
        let mut dem = Raster {
            geom: geom.clone(),
            data: vec![0.0; nx * ny],
        };
        let mut release = vec![0.0; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let x = geom.center(i, j).0;
                let z = if x < 150.0 {
                    (150.0 - x) * t35
                } else {
                    -(x - 150.0) * t5
                };
                // A cross slope, so that both face directions carry a gradient.
                dem.data[j * nx + i] = z + 0.05 * j as f64 * dx;
                if (2..6).contains(&j) && (10..16).contains(&i) {
                    release[j * nx + i] = 5.0;
                }
            }
        }
        for live in [true, false] {
            let mut sc = scene_on(
                dem.clone(),
                release.clone(),
                Friction::Granular(Box::new(GranularParams::default().into())),
                Order::Second,
                60.0,
            );
            sc.numerics.h_min_m = 0.01;
            sc.numerics.live_metric = live;
            sc.numerics.curvature = true;
            sc.erodible_depth = vec![1.5; nx * ny];
            assert!(sc.erodes() && sc.deposits());
            let opts = RunOptions::default();
            let mut sim = Sim::new(&sc, &opts).unwrap();
            sim.finish_pass(None, 0.0, 0);
            sim.reduce_stats().unwrap();
            for _ in 0..150 {
                let dt = if sim.dt_next.is_finite() {
                    sim.dt_next
                } else {
                    0.01
                };
                sim.step(dt).unwrap();
            }
            let fresh = |d: &Raster<f64>| Metric::new(d);
            let Some(lb) = sim.live.as_ref() else {
                assert!(!live);
                let m0 = fresh(&sc.dem);
                assert_eq!(sim.m.cos, m0.cos);
                assert!(sim.bed.iter().zip(&sc.dem.data).any(|(a, b)| a != b));
                continue;
            };
            assert!(
                lb.refreshed > 0,
                "the bed moved past the tolerance somewhere"
            );
            let m0 = fresh(&lb.dem);
            let m = &sim.m;
            assert_eq!(m.cos, m0.cos);
            assert_eq!(m.zx, m0.zx);
            assert_eq!(m.zy, m0.zy);
            assert_eq!(m.tan, m0.tan);
            assert_eq!(m.kx, m0.kx);
            assert_eq!(m.ky, m0.ky);
            assert_eq!(m.kxy, m0.kxy);
            assert_eq!(m.fx.k, m0.fx.k);
            assert_eq!(m.fx.stretch, m0.fx.stretch);
            assert_eq!(m.fy.k, m0.fy.k);
            assert_eq!(m.fy.stretch, m0.fy.stretch);
            let (k, k0) = (sim.curv.as_ref().unwrap(), Curvature::new(&lb.dem));
            assert_eq!((&k.zxx, &k.zxy, &k.zyy), (&k0.zxx, &k0.zxy, &k0.zyy));
            for c in 0..nx * ny {
                assert_eq!(sim.thr[c], 0.01 / m.cos[c], "cell {c}");
                let off = (sim.bed[c] - lb.dem.data[c]).abs();
                assert!(
                    off <= lb.tol[c],
                    "cell {c}: bed {off} m off, tolerance {}",
                    lb.tol[c]
                );
            }
            let moved = sim
                .bed
                .iter()
                .zip(&sc.dem.data)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f64, f64::max);
            println!(
                "live metric: {} refreshes, bed moved up to {moved:.2} m",
                lb.refreshed
            );
        }
    }
}
