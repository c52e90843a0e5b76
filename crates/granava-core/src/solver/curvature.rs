//! The centrifugal term of the bed curvature in the basal normal stress (`numerics.curvature`).
//!
//! A layer following a curved bed at slope-parallel speed u presses on it with the normal
//! acceleration g cosθ + κ u², κ the normal curvature of the bed along the flow (positive where
//! the bed is concave upwards, as at the foot of a slope; Savage & Hutter 1991, J. Fluid Mech.
//! 199; in the form of Fischer, Kowalski & Pudasaini 2012, Cold Reg. Sci. Technol. 74–75, and
//! RAMMS, Christen et al. 2010). For the bed z(x, y) and the horizontal velocity v (unit vector
//! e), the normal curvature of a graph is κ = eᵀ∇∇z e / ((1 + (e·∇z)²) √(1 + |∇z|²)), and
//! u² = |v|² (1 + (e·∇z)²), so
//!
//!   κ u² = cosθ · vᵀ ∇∇z v,   g_n = g cosθ + κ u² = g cosθ (1 + vᵀ∇∇z v / g).
//!
//! The Hessian ∇∇z is the central second difference of the bed (exact on quadratics; O(Δx²)
//! otherwise); a component whose 3-point (or, for z_xy, 4-corner) stencil leaves the domain is
//! taken as 0. g_n replaces g cosθ wherever the friction law uses the normal stress (the
//! Coulomb part of every law: μ of Coulomb and Voellmy, the yield and the plug law of the
//! granular law; the collisional τ = ρ f U² of Eq. 9 does not depend on it). g_n is clipped at
//! `LIFT_OFF` g cosθ (10⁻⁶, i.e. 0 to the friction's Coulomb part): where the flow would lift
//! off (convex crest, κu² < −g cosθ) the Coulomb part vanishes, while the parts that do not
//! depend on the normal stress (Voellmy's u²/ξ, Eq. 9's ρ f U²) stay, so that the friction is
//! continuous across lift-off (a positive floor, not 0, keeps the laws' μ_b = τ/(ρ g_n h)
//! finite). v is the velocity before the friction step
//! (the term is explicit). The pressure gradient keeps g cosθ (the term enters the normal
//! stress of the friction only).

use crate::physics::G;
use crate::terrain::Raster;

/// The floor of g_n / (g cosθ): lift-off.
pub(super) const LIFT_OFF: f64 = 1e-6;

/// The bed's second derivatives per cell (1/m), refreshed with the metric (`live.rs`).
pub(super) struct Curvature {
    nx: usize,
    ny: usize,
    /// 1/Δx².
    r2: f64,
    pub(super) zxx: Vec<f64>,
    pub(super) zxy: Vec<f64>,
    pub(super) zyy: Vec<f64>,
}

impl Curvature {
    pub(super) fn new(dem: &Raster<f64>) -> Self {
        let g = &dem.geom;
        let (nx, ny) = (g.ncols, g.nrows);
        let n = nx * ny;
        let mut k = Self {
            nx,
            ny,
            r2: 1.0 / (g.cell * g.cell),
            zxx: vec![0.0; n],
            zxy: vec![0.0; n],
            zyy: vec![0.0; n],
        };
        for j in 0..ny {
            for i in 0..nx {
                k.set(dem, i, j);
            }
        }
        k
    }

    /// Second differences of cell (i, j); 0 where the stencil leaves the domain.
    pub(super) fn set(&mut self, dem: &Raster<f64>, i: usize, j: usize) {
        let (nx, ny) = (self.nx, self.ny);
        let c = j * nx + i;
        let z = |i: usize, j: usize| dem.data[j * nx + i];
        let zc = z(i, j);
        let (mut xx, mut xy, mut yy) = (0.0, 0.0, 0.0);
        if zc.is_finite() {
            let (w, e) = (i > 0, i + 1 < nx);
            let (s, n) = (j > 0, j + 1 < ny);
            let fin = |v: f64| v.is_finite().then_some(v);
            if w && e
                && let (Some(a), Some(b)) = (fin(z(i - 1, j)), fin(z(i + 1, j)))
            {
                xx = (a - 2.0 * zc + b) * self.r2;
            }
            if s && n
                && let (Some(a), Some(b)) = (fin(z(i, j - 1)), fin(z(i, j + 1)))
            {
                yy = (a - 2.0 * zc + b) * self.r2;
            }
            if w && e && s && n {
                let corners = [
                    z(i + 1, j + 1),
                    z(i - 1, j + 1),
                    z(i + 1, j - 1),
                    z(i - 1, j - 1),
                ];
                if corners.iter().all(|v| v.is_finite()) {
                    xy = 0.25 * (corners[0] - corners[1] - corners[2] + corners[3]) * self.r2;
                }
            }
        }
        self.zxx[c] = xx;
        self.zxy[c] = xy;
        self.zyy[c] = yy;
    }

    /// g_n / g, the normal acceleration of the bed in units of g, for horizontal momentum
    /// (qx, qy) of H (m) in cell c of cos θ `cos`: cosθ (1 + vᵀ∇∇z v / g), at least
    /// `LIFT_OFF` cosθ.
    #[inline(always)]
    pub(super) fn normal_cos(&self, c: usize, qx: f64, qy: f64, h: f64, cos: f64) -> f64 {
        let w =
            (self.zxx[c] * qx * qx + 2.0 * self.zxy[c] * qx * qy + self.zyy[c] * qy * qy) / (h * h);
        cos * (1.0 + w / G).max(LIFT_OFF)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::GridGeom;

    fn raster(nx: usize, ny: usize, dx: f64, z: impl Fn(f64, f64) -> f64) -> Raster<f64> {
        let geom = GridGeom::new(nx, ny, 0.0, 0.0, dx);
        let mut data = vec![0.0; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = geom.center(i, j);
                data[j * nx + i] = z(x, y);
            }
        }
        Raster { geom, data }
    }

    /// A parabolic crest z = −(x − x₀)²/(2R) (R = 50 m) and the same as a hollow: at the apex
    /// (θ = 0, κ = ∓1/R) a flow at 20 m/s along x presses with g ∓ u²/R (= g ∓ 8 m/s²); along
    /// y (no curvature) with g. Central differences are exact on a quadratic: to round-off.
    #[test]
    fn parabolic_crest_and_hollow_change_the_normal_stress_by_u2_over_r() {
        let (dx, r, u, h) = (5.0, 50.0, 20.0, 2.0);
        for sign in [-1.0, 1.0] {
            let dem = raster(21, 5, dx, |x, _| sign * (x - 52.5).powi(2) / (2.0 * r));
            let k = Curvature::new(&dem);
            let c = 2 * 21 + 10;
            let gn = G * k.normal_cos(c, h * u, 0.0, h, 1.0);
            let want = G + sign * u * u / r;
            assert!((gn - want).abs() <= 1e-12 * G, "{sign}: {gn} vs {want}");
            let across = G * k.normal_cos(c, 0.0, h * u, h, 1.0);
            assert!((across - G).abs() <= 1e-12 * G);
        }
    }

    /// A circular valley of radius R = 200 m (z = R − √(R² − x²), concave, κ = 1/R along x at
    /// every point), compared where |x| ≤ 60 m (θ ≤ 17.5°, so that the O(Δx⁴) remainder is
    /// small at these cells): g_n = g cosθ + u²/R with u the slope-parallel speed. The second
    /// difference is O(Δx²): the worst error at Δx = 10 m, against that at 5 m (the same
    /// points), must fall by 4 (within 5 %).
    #[test]
    fn circular_valley_gives_g_cos_plus_u2_over_r_to_second_order() {
        let r = 200.0f64;
        let err = |dx: f64| {
            let n = (200.0 / dx) as usize + 1;
            let x0 = 0.5 * dx * n as f64;
            let dem = raster(n, 3, dx, |x, _| r - (r * r - (x - x0).powi(2)).sqrt());
            let k = Curvature::new(&dem);
            let mut worst: f64 = 0.0;
            for i in 1..n - 1 {
                let x = (i as f64 + 0.5) * dx - x0;
                if x.abs() > 60.0 {
                    continue;
                }
                let slope = x / (r * r - x * x).sqrt();
                let cos = 1.0 / (1.0 + slope * slope).sqrt();
                // Horizontal speed 15 m/s: slope-parallel u = 15 / cosθ.
                let (v, h) = (15.0, 1.5);
                let u = v / cos;
                let gn = G * k.normal_cos(n + i, h * v, 0.0, h, cos);
                let want = G * cos + u * u / r;
                worst = worst.max((gn - want).abs() / want);
            }
            worst
        };
        let (e10, e5) = (err(10.0), err(5.0));
        println!("circular valley: relative error {e10:.2e} at 10 m, {e5:.2e} at 5 m");
        assert!(e10 > 0.0 && e10 < 0.01, "{e10}");
        let ratio = e10 / e5;
        assert!((3.8..=4.2).contains(&ratio), "order: ratio {ratio}");
    }

    /// Over a sharp crest (R = 10 m) at 20 m/s, u²/R = 40 m/s² > g: the flow would lift off, g_n
    /// is the floor, never negative; at 5 m/s (2.5 m/s² < g) it is g − u²/R.
    #[test]
    fn lift_off_clips_the_normal_stress_at_the_floor() {
        let dem = raster(11, 3, 2.0, |x, _| -(x - 11.0).powi(2) / 20.0);
        let k = Curvature::new(&dem);
        assert_eq!(k.normal_cos(11 + 5, 2.0 * 20.0, 0.0, 2.0, 1.0), LIFT_OFF);
        let gn = G * k.normal_cos(11 + 5, 2.0 * 5.0, 0.0, 2.0, 1.0);
        assert!((gn - (G - 2.5)).abs() <= 1e-12 * G, "{gn}");
    }
}
