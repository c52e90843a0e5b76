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

/// A grid on a plane inclined at `slope_deg` down the x axis: `ny` cells across, cell size
/// `dx_slope` measured along the slope, covering slope coordinates [xi_min, xi_max].
#[derive(Clone, Copy, Debug)]
pub struct InclineGrid {
    pub slope_deg: f64,
    pub xi_min: f64,
    pub xi_max: f64,
    pub dx_slope: f64,
    pub ny: usize,
}

/// Scene of a flat-bottomed problem on an inclined plane, uniform across it. Returns the scene
/// and each column's slope coordinate ξ.
pub fn incline_scene(
    grid: InclineGrid,
    depth_of_xi: impl Fn(f64) -> f64,
    friction: Friction,
    order: Order,
    t_end_s: f64,
) -> (Scene, Vec<f64>) {
    let InclineGrid {
        slope_deg,
        xi_min,
        xi_max,
        dx_slope,
        ny,
    } = grid;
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
        snow: Default::default(),
        erosion: Default::default(),
        deposition: Default::default(),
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
            InclineGrid {
                slope_deg: self.slope_deg,
                xi_min: -back,
                xi_max: ahead,
                dx_slope,
                ny,
            },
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

/// A scene on an arbitrary DEM with the verification numerics of [`incline_scene`]
/// (H_min = 1e-6 m, run to `t_end_s`, one series sample per `t_end_s`).
pub fn scene_on(
    dem: Raster<f64>,
    release_depth: Vec<f64>,
    friction: Friction,
    order: Order,
    t_end_s: f64,
) -> Scene {
    let n = dem.geom.len();
    Scene {
        dem,
        release_depth,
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
        snow: Default::default(),
        erosion: Default::default(),
        deposition: Default::default(),
    }
}

/// Savage–Hutter parabolic cap on an incline with Coulomb friction (Hutter et al. 1993), in
/// slope-parallel coordinates (ξ down the fall line, y across).
///
/// 1-D (`radial == false`): h = h0(t)(1 − ξ̂²), ξ̂ = (ξ − ξ_c)/L, u = u_c + ξ̂ L′. Inserting this
/// into h_t + (hu)_ξ = 0 and u_t + u u_ξ = g(sinθ − cosθ tanδ) − g cosθ h_ξ (valid while u > 0
/// everywhere, so the friction has one sign) gives h0 L = const = 3A/4 (A = ∫h dξ = (4/3) h0 L),
/// u_c′ = g(sinθ − cosθ tanδ) and L″ = 2 g cosθ h0 / L = (3/2) g cosθ A / L² (MODEL.md §8).
///
/// 2-D (`radial == true`): h = h0(t)(1 − r²/L²), r² = (ξ − ξ_c)² + y², u = u_c e_ξ + r⃗ L′/L.
/// Continuity now needs h0 L² = const (V = (π/2) h0 L²), and the momentum equation gives the same
/// L″ = 2 g cosθ h0 / L = 2 g cosθ h0(0) L0² / L³; u_c′ is unchanged.
///
/// The solution is valid while the rear moves downslope: u_c′ ≥ L″ at all times, i.e.
/// u_c′ ≥ 2 g cosθ h0(0) / L0 (L″ only decreases).
#[derive(Clone, Copy, Debug)]
pub struct SavageHutterCap {
    pub slope_deg: f64,
    pub delta_deg: f64,
    /// Initial centre depth (m, slope-normal).
    pub h0: f64,
    /// Initial half-length (1-D) or radius (2-D) (m, along the slope).
    pub l0: f64,
    /// Initial centre ξ_c(0) (m).
    pub xi0: f64,
    pub radial: bool,
}

impl SavageHutterCap {
    fn gn(&self) -> f64 {
        G * self.slope_deg.to_radians().cos()
    }
    /// Centre acceleration u_c′ = g(sinθ − cosθ tanδ).
    pub fn accel(&self) -> f64 {
        let th = self.slope_deg.to_radians();
        G * (th.sin() - th.cos() * self.delta_deg.to_radians().tan())
    }
    /// L″ as a function of L.
    pub fn l_accel(&self, l: f64) -> f64 {
        let p = if self.radial { 3 } else { 2 };
        2.0 * self.gn() * self.h0 * self.l0.powi(p - 1) / l.powi(p)
    }
    /// Whether the similarity solution holds (the rear never moves upslope).
    pub fn valid(&self) -> bool {
        self.accel() >= self.l_accel(self.l0)
    }
    /// (L, L′) at time t, by RK4 on L″ = f(L) from L(0) = L0, L′(0) = 0 (step ≤ 1 ms).
    pub fn half_length(&self, t: f64) -> (f64, f64) {
        let n = ((t / 1e-3).ceil() as usize).max(1);
        let dt = t / n as f64;
        let (mut l, mut v) = (self.l0, 0.0);
        for _ in 0..n {
            let f = |l: f64| self.l_accel(l);
            let (k1l, k1v) = (v, f(l));
            let (k2l, k2v) = (v + 0.5 * dt * k1v, f(l + 0.5 * dt * k1l));
            let (k3l, k3v) = (v + 0.5 * dt * k2v, f(l + 0.5 * dt * k2l));
            let (k4l, k4v) = (v + dt * k3v, f(l + dt * k3l));
            l += dt / 6.0 * (k1l + 2.0 * k2l + 2.0 * k3l + k4l);
            v += dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        }
        (l, v)
    }
    /// Centre position ξ_c(t) = ξ0 + ½ u_c′ t².
    pub fn centre(&self, t: f64) -> f64 {
        self.xi0 + 0.5 * self.accel() * t * t
    }
    /// Centre depth h0(t) = h0(0)·(L0/L)^d, d = 1 (1-D) or 2 (2-D).
    pub fn centre_depth(&self, l: f64) -> f64 {
        let p = if self.radial { 2 } else { 1 };
        self.h0 * (self.l0 / l).powi(p)
    }
    /// Exact slope-normal depth at slope coordinates (ξ, y) given (L, ξ_c) from `half_length`
    /// and `centre` (y is ignored in 1-D).
    pub fn depth_with(&self, xi: f64, y: f64, l: f64, xc: f64) -> f64 {
        let r2 = ((xi - xc) / l).powi(2) + if self.radial { (y / l).powi(2) } else { 0.0 };
        (self.centre_depth(l) * (1.0 - r2)).max(0.0)
    }
    /// Exact slope-normal depth at (ξ, y) and time t.
    pub fn depth(&self, xi: f64, y: f64, t: f64) -> f64 {
        let (l, _) = self.half_length(t);
        self.depth_with(xi, y, l, self.centre(t))
    }
    /// The scene on a plane inclined down x (cell `dx_slope` along the slope, slope coordinates
    /// [xi_min, xi_max]), `ny` rows across centred on y = 0. Returns the scene, each column's ξ
    /// and each row's y.
    pub fn scene(
        &self,
        xi_min: f64,
        xi_max: f64,
        dx_slope: f64,
        ny: usize,
        order: Order,
        t_end: f64,
    ) -> (Scene, Vec<f64>, Vec<f64>) {
        let cap = *self;
        let (mut sc, xis) = incline_scene(
            InclineGrid {
                slope_deg: self.slope_deg,
                xi_min,
                xi_max,
                dx_slope,
                ny,
            },
            |_| 0.0,
            Friction::Coulomb {
                mu: self.delta_deg.to_radians().tan(),
            },
            order,
            t_end,
        );
        // Rows across the slope: the horizontal cell size, centred on y = 0.
        let g = sc.dem.geom.clone();
        let dy = g.cell;
        let ys: Vec<f64> = (0..ny)
            .map(|j| (j as f64 + 0.5 - 0.5 * ny as f64) * dy)
            .collect();
        sc.dem.geom.y_min = -0.5 * ny as f64 * dy;
        for (j, y) in ys.iter().enumerate() {
            for (i, xi) in xis.iter().enumerate() {
                sc.release_depth[g.idx(i, j)] = cap.depth_with(*xi, *y, cap.l0, cap.xi0);
            }
        }
        (sc, xis, ys)
    }
}
