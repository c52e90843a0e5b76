//! Planes turned on the grid (issue #33, item 3): the pressure tensor of the slope metric,
//! K = g cos²θ (I − cos²θ ∇z∇zᵀ), and the isotropic bed stretch 1 + |∇z|² make a flow on a
//! plane whose fall line runs at 22.5° or 45° to the grid the flow on the grid-aligned plane
//! (docs/MODEL.md §7). On 30° and 45° planes turned by 0°, 22.5° and 45°:
//!
//! - a frictionless paraboloid cap spreading for 2 s: its front along the fall line within one
//!   cell, and its second moment across the fall line within 2 %, of the unturned run;
//! - the small-amplitude wave speed along and across the fall line within 1 % of √(H₀λ),
//!   λ = g cos⁴θ along and g cos²θ across.
//!
//! The per-direction metric of before (k_x = g cos²θ/(1 + z_x²), stretch 1 + s²) gives g/3 in
//! both directions on a 45° plane turned by 45°, where the tensor has g/4 along the fall line
//! and g/2 across: these checks fail there by far (figures in the commit message).

use granava::physics::{Friction, G};
use granava::scene::{Order, Scene};
use granava::solver::{Outcome, RunOptions, run};
use granava::terrain::{GridGeom, Raster};
use granava::verify::scene_on;

/// Runs a scene and checks what must hold for every run (`verify::check_physical`).
fn checked(sc: &Scene, opts: &RunOptions) -> Outcome {
    let out = run(sc, opts, &mut ()).expect("run failed");
    if let Err(e) = granava::verify::check_physical(&out) {
        panic!("{e}");
    }
    out
}

/// A plane of slope `theta` (rad) whose fall line points along (cos φ, sin φ) in the grid,
/// z = −tanθ (x cosφ + y sinφ), on the bounding box of the rectangle ξ ∈ [xi.0, xi.1],
/// ζ ∈ [−zeta, zeta] of the horizontal fall-line coordinates (ξ down the fall line, ζ across).
struct Plane {
    theta: f64,
    phi: f64,
    geom: GridGeom,
}

impl Plane {
    fn new(theta: f64, phi: f64, dx: f64, xi: (f64, f64), zeta: f64) -> Self {
        let (s, c) = phi.sin_cos();
        let corners = [(xi.0, -zeta), (xi.0, zeta), (xi.1, -zeta), (xi.1, zeta)]
            .map(|(a, b)| (a * c - b * s, a * s + b * c));
        let lo = |f: fn(&(f64, f64)) -> f64| corners.iter().map(f).fold(f64::INFINITY, f64::min);
        let hi =
            |f: fn(&(f64, f64)) -> f64| corners.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
        let (x0, x1, y0, y1) = (lo(|p| p.0), hi(|p| p.0), lo(|p| p.1), hi(|p| p.1));
        let nx = ((x1 - x0) / dx).ceil() as usize;
        let ny = ((y1 - y0) / dx).ceil() as usize;
        Self {
            theta,
            phi,
            geom: GridGeom::new(nx, ny, x0, y0, dx),
        }
    }

    /// (ξ, ζ) of the centre of cell c.
    fn coords(&self, c: usize) -> (f64, f64) {
        let g = &self.geom;
        let (x, y) = g.center(c % g.ncols, c / g.ncols);
        let (s, co) = self.phi.sin_cos();
        (x * co + y * s, -x * s + y * co)
    }

    fn dem(&self) -> Raster<f64> {
        let mut dem = Raster::filled(self.geom.clone(), 0.0);
        for c in 0..self.geom.len() {
            dem.data[c] = -self.theta.tan() * self.coords(c).0;
        }
        dem
    }

    /// A frictionless second-order scene with slope-normal release depth `h(ξ, ζ)`.
    fn scene(&self, h: impl Fn(f64, f64) -> f64, t_end: f64) -> Scene {
        let rel = (0..self.geom.len())
            .map(|c| {
                let (a, b) = self.coords(c);
                h(a, b)
            })
            .collect();
        scene_on(
            self.dem(),
            rel,
            Friction::Coulomb { mu: 0.0 },
            Order::Second,
            t_end,
        )
    }
}

const TURNS_DEG: [f64; 3] = [0.0, 22.5, 45.0];
const SLOPES_DEG: [f64; 2] = [30.0, 45.0];

/// Front along the fall line (largest ξ where h > 0.05 m) and second moment across it
/// (H-weighted variance of ζ) of a frictionless paraboloid cap (h₀ = 2 m, R = 5 m along the
/// slope) after 2 s, the release rescaled to the cap's exact volume π R² h₀/2 on every grid.
fn cap_spread(theta: f64, phi: f64, dx: f64) -> (f64, f64) {
    let (h0, r, t) = (2.0, 5.0, 2.0);
    let cos = theta.cos();
    let travel = 0.5 * G * theta.sin() * cos * t * t;
    let p = Plane::new(theta, phi, dx, (-r - 14.0, travel + r + 16.0), r + 15.0);
    let cap = |xi: f64, zeta: f64| h0 * (1.0 - ((xi / cos).powi(2) + zeta * zeta) / (r * r));
    let mut sc = p.scene(|a, b| cap(a, b).max(0.0), t);
    // H = h/cosθ per horizontal area: the volume of the sampled cap, rescaled to the exact one.
    let vol: f64 = sc.release_depth.iter().sum::<f64>() / cos * dx * dx;
    let exact = std::f64::consts::PI * r * r * h0 / 2.0;
    sc.release_depth.iter_mut().for_each(|h| *h *= exact / vol);
    let out = checked(&sc, &RunOptions::default());
    let (mut front, mut m, mut mz, mut mzz) = (f64::NEG_INFINITY, 0.0, 0.0, 0.0);
    for (c, h) in out.final_depth.iter().enumerate() {
        let (a, b) = p.coords(c);
        if *h > 0.05 {
            front = front.max(a);
        }
        m += h;
        mz += h * b;
        mzz += h * b * b;
    }
    // Nothing may reach the grid's edges.
    assert!(out.budget.outflow_m3.abs() < 1e-9 * exact, "outflow");
    (front, mzz / m - (mz / m).powi(2))
}

#[test]
fn turned_cap_spreads_as_the_aligned_one() {
    let dx = 0.5;
    let mut fails = vec![];
    for th in SLOPES_DEG {
        let theta = th.to_radians();
        let (f0, m0) = cap_spread(theta, 0.0, dx);
        println!("cap {th}° turned 0°: front {f0:.3} m, lateral moment {m0:.3} m²");
        for phi in &TURNS_DEG[1..] {
            let (f, m) = cap_spread(theta, phi.to_radians(), dx);
            let (df, dm) = ((f - f0) / dx, m / m0 - 1.0);
            println!(
                "cap {th}° turned {phi}°: front {f:.3} m ({df:+.2} cells), lateral moment {m:.3} m² ({:+.2} %)",
                100.0 * dm
            );
            if df.abs() > 1.0 || dm.abs() > 0.02 {
                fails.push(format!("{th}° turned {phi}°: {df:+.2} cells, {dm:+.4}"));
            }
        }
    }
    assert!(fails.is_empty(), "{fails:?}");
}

/// Speed of a small wave (a Gaussian ridge δH = 10⁻³ H₀ exp(−d²/2σ²), σ = 1.5 m, on a layer
/// H₀ = 1 m) along (`along`) or across the fall line, frictionless: the ridge splits into two
/// pulses, and the distance between their centroids (of δh, in the layer's frame, over a band
/// of the ridge away from the grid's edges) grows at twice the wave speed √(H₀λ); taken between
/// t = 3 s and 4.5 s, when the pulses are apart.
///
/// The scheme's own error in that speed is of second order in Δx/σ and the same on the
/// unturned grid, where the metric of before was already exact (the limited free-surface slope
/// over a steep bed, along the fall line): measured +1.4 % at Δx/σ = 1/4, +0.6 % at 1/6, +0.3 %
/// at 1/8 on the 45° plane unturned. Δx/σ = 1/6 (Δx = 0.25 m) keeps it under the 1 % asked.
fn wave_speed(theta: f64, phi: f64, along: bool, dx: f64) -> f64 {
    let (h0, eps, sigma, t1, t2) = (1.0, 1e-3, 1.5, 3.0, 4.5);
    let (c2, tan) = (theta.cos().powi(2), theta.tan());
    let c_along = (h0 * G * c2 * c2).sqrt();
    let c_across = (h0 * G * c2).sqrt();
    let c = if along { c_along } else { c_across };
    // Horizontal acceleration of the layer, g cos²θ tanθ, and its travel by t2.
    let acc = G * c2 * tan;
    let travel = 0.5 * acc * t2 * t2;
    // The band measured: ±reach along the wave's direction, ±band across it; a margin on every
    // side of twice the distance the fastest wave covers by t2. The edges' disturbances (the
    // wall the layer pulls away from, the open edges) are spread by the scheme ahead of their
    // k → 0 speed: with one such distance they reach the band on the unturned grids.
    let (reach, band) = (c * t2 + 5.0 * sigma, 2.0);
    let margin = 2.0 * c_across * t2 + 2.0;
    let (xi, zeta) = if along {
        ((-reach - margin, travel + reach + margin), band + margin)
    } else {
        ((-band - margin, travel + band + margin), reach + margin)
    };
    let p = Plane::new(theta, phi, dx, xi, zeta);
    let cos = theta.cos();
    let sc = {
        let ridge = |a: f64, b: f64| {
            let d = if along { a } else { b };
            h0 * (1.0 + eps * (-d * d / (2.0 * sigma * sigma)).exp())
        };
        let mut sc = p.scene(|a, b| ridge(a, b) * cos, t2);
        sc.numerics.series_interval_s = 1.0;
        sc
    };
    let opts = RunOptions {
        snapshot_times_s: vec![t1, t2],
        ..RunOptions::default()
    };
    let out = checked(&sc, &opts);
    assert_eq!(out.snapshots.len(), 2);
    let sep = |s: &granava::solver::Snapshot| {
        let shift = 0.5 * acc * s.t_s * s.t_s;
        let (mut ml, mut xl, mut mr, mut xr) = (0.0, 0.0, 0.0, 0.0);
        for (c, h) in s.depth.iter().enumerate() {
            let (a, b) = p.coords(c);
            let (d, w) = if along {
                (a - shift, b)
            } else {
                (b, a - shift)
            };
            if d.abs() > reach || w.abs() > band {
                continue;
            }
            let dh = h - h0 * cos;
            if d < 0.0 {
                ml += dh;
                xl += dh * d;
            } else {
                mr += dh;
                xr += dh * d;
            }
        }
        xr / mr - xl / ml
    };
    let (s1, s2) = (sep(&out.snapshots[0]), sep(&out.snapshots[1]));
    (s2 - s1) / (2.0 * (t2 - t1))
}

#[test]
fn small_waves_run_at_the_tensor_speeds() {
    let dx = 0.25;
    let mut fails = vec![];
    for th in SLOPES_DEG {
        let theta = th.to_radians();
        let c2 = theta.cos().powi(2);
        for phi in TURNS_DEG {
            for along in [true, false] {
                let lambda = if along { G * c2 * c2 } else { G * c2 };
                let exact = lambda.sqrt();
                let got = wave_speed(theta, phi.to_radians(), along, dx);
                let e = got / exact - 1.0;
                let dir = if along { "along" } else { "across" };
                println!(
                    "wave {th}° turned {phi}° {dir}: {got:.4} m/s, exact {exact:.4} m/s ({:+.3} %)",
                    100.0 * e
                );
                if e.abs() > 0.01 {
                    fails.push(format!("{th}° turned {phi}° {dir}: {e:+.4}"));
                }
            }
        }
    }
    assert!(fails.is_empty(), "{fails:?}");
}
