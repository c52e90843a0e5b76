//! Closed-form verification cases (MODEL.md §8): scene builders, exact solutions and error
//! norms. Used by the tests and by `granava verify`.

use crate::physics::{Friction, G};
use crate::scene::{Numerics, Order, Scene, StopRule};
use crate::terrain::{GridGeom, Raster};

/// Error norms of a computed field against an exact one.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Errors {
    pub rel_l1: f64,
    pub rel_l2: f64,
    pub rel_linf: f64,
}

/// Relative L1, L2 and L∞ errors of `num` against `exact` (same length).
pub fn errors(num: &[f64], exact: &[f64]) -> Errors {
    let (mut d1, mut d2, mut dinf, mut e1, mut e2, mut einf) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (a, b) in num.iter().zip(exact) {
        let d = (a - b).abs();
        d1 += d;
        d2 += d * d;
        dinf = dinf.max(d);
        e1 += b.abs();
        e2 += b * b;
        einf = einf.max(b.abs());
    }
    let q = |d: f64, e: f64| if e > 0.0 { d / e } else { d };
    Errors {
        rel_l1: q(d1, e1),
        rel_l2: q(d2.sqrt(), e2.sqrt()),
        rel_linf: q(dinf, einf),
    }
}

/// Scene of a flat-bottomed problem on a plane inclined at `slope_deg` down the x axis, with
/// `ny` cells across (uniform in y), cell size `dx_slope` measured along the slope, covering
/// slope coordinates [xi_min, xi_max]. Returns the scene and each column's slope coordinate ξ.
pub fn incline_scene(
    slope_deg: f64,
    xi_min: f64,
    xi_max: f64,
    dx_slope: f64,
    ny: usize,
    depth_of_xi: impl Fn(f64) -> f64,
    friction: Friction,
    order: Order,
    t_end_s: f64,
) -> (Scene, Vec<f64>) {
    let th = slope_deg.to_radians();
    let dxh = dx_slope * th.cos();
    let nx = ((xi_max - xi_min) / dx_slope).round() as usize;
    let geom = GridGeom::new(nx, ny, xi_min * th.cos(), 0.0, dxh);
    let mut dem = Raster::filled(geom.clone(), 0.0);
    let mut xis = Vec::with_capacity(nx);
    for i in 0..nx {
        let (x, _) = geom.center(i, 0);
        xis.push(x / th.cos());
        for j in 0..ny {
            dem.set(i, j, -th.tan() * x);
        }
    }
    let mut release = vec![0.0; geom.len()];
    for j in 0..ny {
        for (i, xi) in xis.iter().enumerate() {
            release[geom.idx(i, j)] = depth_of_xi(*xi).max(0.0);
        }
    }
    let n = geom.len();
    let scene = Scene {
        dem,
        release_depth: release,
        release_outline: vec![],
        inflow: None,
        erodible_depth: vec![0.0; n],
        friction,
        numerics: Numerics {
            order,
            h_min_m: 1e-6,
            t_end_s,
            stop: StopRule::TEnd,
            series_interval_s: t_end_s,
            ..Numerics::default()
        },
        density_kg_m3: 300.0,
        thalweg: None,
        thalweg_s: None,
        front_depth_m: 1e-3,
    };
    (scene, xis)
}

/// Dam break on an incline with Coulomb friction (Mangeney et al. 2000).
#[derive(Clone, Copy, Debug)]
pub struct DamBreak {
    pub slope_deg: f64,
    pub delta_deg: f64,
    pub h0: f64,
}

impl DamBreak {
    /// The MODEL.md case: θ = 35°, δ = 25°, h0 = 1 m.
    pub fn standard() -> Self {
        Self {
            slope_deg: 35.0,
            delta_deg: 25.0,
            h0: 1.0,
        }
    }
    fn m_c0(&self) -> (f64, f64, f64) {
        let th = self.slope_deg.to_radians();
        let gn = G * th.cos();
        (
            gn * (th.tan() - self.delta_deg.to_radians().tan()),
            (gn * self.h0).sqrt(),
            gn,
        )
    }
    /// Exact slope-normal depth at slope coordinate ξ (dam at ξ = 0, reservoir behind).
    pub fn depth(&self, xi: f64, t: f64) -> f64 {
        let (m, c0, gn) = self.m_c0();
        if t <= 0.0 {
            return if xi < 0.0 { self.h0 } else { 0.0 };
        }
        let s = xi - 0.5 * m * t * t;
        if s <= -c0 * t {
            self.h0
        } else if s < 2.0 * c0 * t {
            (2.0 * c0 * t - xi + 0.5 * m * t * t).powi(2) / (9.0 * gn * t * t)
        } else {
            0.0
        }
    }
    /// Front position ξ_f(t).
    pub fn front(&self, t: f64) -> f64 {
        let (m, c0, _) = self.m_c0();
        2.0 * c0 * t + 0.5 * m * t * t
    }
    /// A finite reservoir long enough that its upper end does not disturb [rarefaction, front]
    /// by time `t_end`, on a grid of spacing `dx_slope` along the slope.
    pub fn scene(&self, dx_slope: f64, ny: usize, order: Order, t_end: f64) -> (Scene, Vec<f64>) {
        let (_, c0, _) = self.m_c0();
        let back = 2.5 * c0 * t_end + 10.0;
        let ahead = self.front(t_end) + 20.0;
        let h0 = self.h0;
        incline_scene(
            self.slope_deg,
            -back,
            ahead,
            dx_slope,
            ny,
            move |xi| {
                if xi < 0.0 && xi > -back + 1e-9 {
                    h0
                } else {
                    0.0
                }
            },
            Friction::Coulomb {
                mu: self.delta_deg.to_radians().tan(),
            },
            order,
            t_end,
        )
    }
    /// The region compared: where the exact solution is disturbed by the dam break but not by
    /// the reservoir's far end.
    pub fn window(&self, t: f64) -> (f64, f64) {
        let (m, c0, _) = self.m_c0();
        (-c0 * t + 0.5 * m * t * t - 5.0, self.front(t) + 5.0)
    }
}
