//! Closed-form verification cases (docs/MODEL.md §8): scene builders, exact solutions and error
//! norms. Used by the tests and by `granava verify`.

use crate::physics::friction::Granular;
use crate::physics::granular::GranularParams;
use crate::physics::{Friction, G};
use crate::scene::{Numerics, Order, Scene, StopRule};
use crate::solver::{Budget, Outcome, Snapshot};
use crate::terrain::{GridGeom, Raster, Synthetic, SyntheticError};

/// Error norms of a computed field against an exact one.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Errors {
    pub rel_l1: f64,
    pub rel_l2: f64,
    pub rel_linf: f64,
}

/// Errors of one run against a closed form: depth, momentum (slope-normal depth × slope-parallel
/// speed) and the position of a depth contour at the front.
#[derive(Clone, Copy, Debug, Default)]
pub struct Comparison {
    pub h: Errors,
    pub hu: Errors,
    /// Numerical minus exact slope coordinate (m) of the front contour.
    pub front_error_m: f64,
}

/// Numerical front: furthest ξ of the row starting at `row0` where h > h_f.
pub fn front_at(depth: &[f64], row0: usize, xis: &[f64], hf: f64) -> f64 {
    xis.iter()
        .enumerate()
        .filter(|(i, _)| depth[row0 + i] > hf)
        .map(|(_, x)| *x)
        .fold(f64::NEG_INFINITY, f64::max)
}

/// cosθ of each cell as the solver computes it (central-difference gradient).
pub fn cos_field(dem: &Raster<f64>) -> Vec<f64> {
    let g = &dem.geom;
    let mut c = vec![1.0; g.len()];
    for j in 0..g.nrows {
        for i in 0..g.ncols {
            let (gx, gy) = crate::terrain::gradient(dem, i, j);
            c[g.idx(i, j)] = (1.0 / (1.0 + gx * gx + gy * gy)).sqrt();
        }
    }
    c
}

/// Mass-weighted centre (x, z) of a slope-normal depth field (weights H = h/cosθ).
pub fn centre_xz(dem: &Raster<f64>, depth: &[f64], cos: &[f64]) -> (f64, f64) {
    let g = &dem.geom;
    let (mut m, mut mx, mut mz) = (0.0, 0.0, 0.0);
    for j in 0..g.nrows {
        for i in 0..g.ncols {
            let c = g.idx(i, j);
            let w = depth[c] / cos[c];
            m += w;
            mx += w * g.center(i, j).0;
            mz += w * dem.data[c];
        }
    }
    (mx / m, mz / m)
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
    (scene_on(dem, release, friction, order, t_end_s), xis)
}

/// Dam break on an incline with Coulomb friction (Mangeney et al. 2000).
#[derive(Clone, Copy, Debug)]
pub struct DamBreak {
    pub slope_deg: f64,
    pub delta_deg: f64,
    pub h0: f64,
}

impl DamBreak {
    /// The docs/MODEL.md case: θ = 35°, δ = 25°, h0 = 1 m.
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
    /// Exact slope-parallel speed where the material is (0 where dry): m t behind the
    /// rarefaction, (2/3)(ξ/t + c0 + m t) in the fan.
    pub fn velocity(&self, xi: f64, t: f64) -> f64 {
        let (m, c0, _) = self.m_c0();
        if t <= 0.0 {
            return 0.0;
        }
        let s = xi - 0.5 * m * t * t;
        if s <= -c0 * t {
            m * t
        } else if s < 2.0 * c0 * t {
            2.0 / 3.0 * (xi / t + c0 + m * t)
        } else {
            0.0
        }
    }
    /// Exact ξ where h = h_f near the tip: (2c0t − s)² = 9 g cosθ t² h_f, s = ξ − m t²/2.
    pub fn contour(&self, t: f64, hf: f64) -> f64 {
        let (_, _, gn) = self.m_c0();
        self.front(t) - 3.0 * t * (gn * hf).sqrt()
    }
    /// Numerical against exact depth and momentum over [`window`](Self::window) on one grid
    /// row (`depth`, `speed` of that row, columns at `xis`), and the signed error (m, numerical
    /// − exact) of the h = `hf` contour.
    pub fn compare(
        &self,
        xis: &[f64],
        depth: &[f64],
        speed: &[f64],
        t: f64,
        hf: f64,
    ) -> Comparison {
        let (lo, hi) = self.window(t);
        let (mut nh, mut eh, mut nq, mut eq) = (vec![], vec![], vec![], vec![]);
        for (i, xi) in xis.iter().enumerate() {
            if *xi >= lo && *xi <= hi {
                let h = self.depth(*xi, t);
                nh.push(depth[i]);
                eh.push(h);
                nq.push(depth[i] * speed[i]);
                eq.push(h * self.velocity(*xi, t));
            }
        }
        Comparison {
            h: errors(&nh, &eh),
            hu: errors(&nq, &eq),
            front_error_m: front_at(depth, 0, xis, hf) - self.contour(t, hf),
        }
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
        secondary: vec![],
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
        resistance: None,
        dams: vec![],
    }
}

/// Savage–Hutter parabolic cap on an incline with Coulomb friction (Hutter et al. 1993), in
/// slope-parallel coordinates (ξ down the fall line, y across).
///
/// 1-D (`radial == false`): h = h0(t)(1 − ξ̂²), ξ̂ = (ξ − ξ_c)/L, u = u_c + ξ̂ L′. Inserting this
/// into h_t + (hu)_ξ = 0 and u_t + u u_ξ = g(sinθ − cosθ tanδ) − g cosθ h_ξ (valid while u > 0
/// everywhere, so the friction has one sign) gives h0 L = const = 3A/4 (A = ∫h dξ = (4/3) h0 L),
/// u_c′ = g(sinθ − cosθ tanδ) and L″ = 2 g cosθ h0 / L = (3/2) g cosθ A / L² (docs/MODEL.md §8).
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
    /// Exact slope-parallel velocity (u_ξ, u_y) at (ξ, y) given (L, L′) from `half_length` and
    /// the time t: u = u_c e_ξ + (ξ − ξ_c, y) L′/L (no y part in 1-D).
    pub fn velocity_with(&self, xi: f64, y: f64, t: f64, l: f64, lp: f64) -> (f64, f64) {
        let uc = self.accel() * t;
        (
            uc + (xi - self.centre(t)) * lp / l,
            if self.radial { y * lp / l } else { 0.0 },
        )
    }
    /// Exact slope-parallel velocity at (ξ, y) and time t.
    pub fn velocity(&self, xi: f64, y: f64, t: f64) -> (f64, f64) {
        let (l, lp) = self.half_length(t);
        self.velocity_with(xi, y, t, l, lp)
    }
    /// Numerical against exact depth and momentum h|u| over the whole grid (columns at `xis`,
    /// rows at `ys`), and the signed error (m) of the h = `hf` contour at the leading edge
    /// along the row nearest y = 0.
    pub fn compare(
        &self,
        xis: &[f64],
        ys: &[f64],
        depth: &[f64],
        speed: &[f64],
        t: f64,
        hf: f64,
    ) -> Comparison {
        let (l, lp) = self.half_length(t);
        let xc = self.centre(t);
        let nx = xis.len();
        let (mut nh, mut eh, mut nq, mut eq) = (vec![], vec![], vec![], vec![]);
        for (j, y) in ys.iter().enumerate() {
            for (i, xi) in xis.iter().enumerate() {
                let c = j * nx + i;
                let h = self.depth_with(*xi, *y, l, xc);
                let (u, v) = self.velocity_with(*xi, *y, t, l, lp);
                nh.push(depth[c]);
                eh.push(h);
                nq.push(depth[c] * speed[c]);
                eq.push(h * (u * u + v * v).sqrt());
            }
        }
        let mid = (0..ys.len())
            .min_by(|a, b| ys[*a].abs().total_cmp(&ys[*b].abs()))
            .unwrap_or(0);
        let y = ys.get(mid).copied().unwrap_or(0.0);
        // Leading edge of the exact contour on that row: h0(t)(1 − ((ξ − ξ_c)² + y²)/L²) = h_f.
        let r2 = 1.0 - hf / self.centre_depth(l) - if self.radial { (y / l).powi(2) } else { 0.0 };
        let exact = xc + l * r2.max(0.0).sqrt();
        Comparison {
            h: errors(&nh, &eh),
            hu: errors(&nq, &eq),
            front_error_m: front_at(depth, mid * nx, xis, hf) - exact,
        }
    }
    /// [`scene`](Self::scene) covering the cap from its initial rear to its front at `t_end`
    /// with 6 m to spare; 3 rows in 1-D, rows to 4 m beyond the final radius in 2-D.
    pub fn scene_until(
        &self,
        dx_slope: f64,
        order: Order,
        t_end: f64,
    ) -> (Scene, Vec<f64>, Vec<f64>) {
        let (l_end, _) = self.half_length(t_end);
        let lo = self.xi0 - self.l0 - 6.0;
        let hi = self.centre(t_end) + l_end + 6.0;
        let dxh = dx_slope * self.slope_deg.to_radians().cos();
        let ny = if self.radial {
            2 * ((l_end + 4.0) / dxh).ceil() as usize
        } else {
            3
        };
        self.scene(lo, hi, dx_slope, ny, order, t_end)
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

/// The discrete lake at rest of the scheme on a bed z = f(x): H + z̃ constant, with z̃ built
/// from the face rule Δz̃ = Δz (1 + s² + t²), s = Δz/Δx, t = 0 (the gradient across, zero on
/// such a bed). (A flat free surface in z is *not* the scheme's equilibrium on a bumpy bed.)
pub fn stretched_bed(f: &[f64], dx: f64) -> Vec<f64> {
    let mut zt = vec![f[0]; f.len()];
    for i in 1..f.len() {
        let d = f[i] - f[i - 1];
        let s = d / dx;
        zt[i] = zt[i - 1] + d * (1.0 + s * s);
    }
    zt
}

/// Frictionless lake at rest (H + z̃ constant, `eta` the level in z̃ units), `nx` × `ny` cells
/// of `dx`, run for 20 s with one series sample a second. Without `fy`: on the bed z = f(x)
/// (sines of 20 m and 11 m, slope ≤ 0.21), with dry islands at low levels. With `fy`: on the
/// plane z = x′/32 + y′/64 (x′, y′ from the grid's centre), oblique to the grid, so that the
/// metric's cross coefficient k_xy is not zero (`plane_lake_scene`).
///
/// Only beds on which (1 + |∇z|²) ∇z is a gradient have a lake at rest, in the model as in the
/// scheme (its equilibrium is K ∇H = −g c² ∇z, i.e. ∇H = −(1 + |∇z|²) ∇z): planes in any
/// orientation, beds along one grid axis; not z = f(x) + g(y) with both curved.
pub fn lake_scene(nx: usize, ny: usize, dx: f64, eta: f64, order: Order, fy: bool) -> Scene {
    use std::f64::consts::PI;
    if fy {
        return plane_lake_scene(nx, ny, dx, (1.0 / 32.0, 1.0 / 64.0), eta, order);
    }
    let f: Vec<f64> = (0..nx)
        .map(|i| {
            let x = (i as f64 + 0.5) * dx;
            0.4 * (2.0 * PI * x / 20.0).sin() + 0.15 * (2.0 * PI * x / 11.0).cos()
        })
        .collect();
    let ft = stretched_bed(&f, dx);
    let geom = GridGeom::new(nx, ny, 0.0, 0.0, dx);
    let mut dem = Raster::filled(geom.clone(), 0.0);
    for j in 0..ny {
        for (i, fi) in f.iter().enumerate() {
            dem.set(i, j, *fi);
        }
    }
    let cos = cos_field(&dem);
    let mut rel = vec![0.0; geom.len()];
    for j in 0..ny {
        for (i, fi) in ft.iter().enumerate() {
            let c = geom.idx(i, j);
            rel[c] = (eta - fi).max(0.0) * cos[c];
        }
    }
    let mut sc = scene_on(dem, rel, Friction::Coulomb { mu: 0.0 }, order, 20.0);
    sc.numerics.series_interval_s = 1.0;
    sc
}

/// Frictionless lake at rest on the plane z = a x′ + b y′ (`(a, b)` the gradient, x′, y′ from
/// the grid's centre): H = η − (1 + a² + b²) z where positive, a shore where not. Gradients and
/// cell size that are short binary fractions (1/32, 1/64, 1 m) make every face's s and t,
/// hence its stretch, the same bits, so z̃ = (1 + a² + b²) z holds to the last rounding.
pub fn plane_lake_scene(
    nx: usize,
    ny: usize,
    dx: f64,
    (a, b): (f64, f64),
    eta: f64,
    order: Order,
) -> Scene {
    let geom = GridGeom::new(nx, ny, 0.0, 0.0, dx);
    let (xc, yc) = (0.5 * nx as f64 * dx, 0.5 * ny as f64 * dx);
    let mut dem = Raster::filled(geom.clone(), 0.0);
    for j in 0..ny {
        for i in 0..nx {
            let (x, y) = ((i as f64 + 0.5) * dx - xc, (j as f64 + 0.5) * dx - yc);
            dem.set(i, j, a * x + b * y);
        }
    }
    let cos = cos_field(&dem);
    let q = 1.0 + a * a + b * b;
    let rel = (0..geom.len())
        .map(|c| (eta - q * dem.data[c]).max(0.0) * cos[c])
        .collect();
    let mut sc = scene_on(dem, rel, Friction::Coulomb { mu: 0.0 }, order, 20.0);
    sc.numerics.series_interval_s = 1.0;
    sc
}

/// A sliding block: a 1-D parabolic cap (h0 = 1 m, L0 = 10 m, centred 15 m down the slope, a
/// valid [`SavageHutterCap`]) on a 30° plane of 100 m that runs out over a circular transition
/// (R = 30 m) onto 150 m of flat ground, Coulomb μ = tan 20°, 4 m wide.
///
/// While the whole mass slides on the plane its centre obeys dU/dt = g(sinθ − μ cosθ) exactly
/// (the plug); a point mass on the path stops where Δz = μ Δx (the energy line, exact for the
/// model's friction, which has no curvature term).
#[derive(Clone, Copy, Debug)]
pub struct SlidingBlock {
    pub slope_deg: f64,
    pub mu_deg: f64,
    /// Time (s) of the plug check, while the block is on the plane.
    pub t_plug: f64,
}

/// What a sliding-block run gives against its exact references.
#[derive(Clone, Copy, Debug)]
pub struct BlockResult {
    /// Centre-of-mass shift along the slope at `t_plug` (m) and ½at².
    pub shift: f64,
    pub shift_exact: f64,
    /// Mass-weighted mean speed at `t_plug` (m/s) and a·t.
    pub speed: f64,
    pub speed_exact: f64,
    /// Horizontal travel of the centre of mass to the deposit (m) and the energy line's Δz/μ.
    pub travel: f64,
    pub reach: f64,
    /// tan α = Δz/Δx of the centres.
    pub tan_alpha: f64,
}

impl SlidingBlock {
    pub fn standard() -> Self {
        Self {
            slope_deg: 30.0,
            mu_deg: 20.0,
            t_plug: 4.0,
        }
    }
    pub fn mu(&self) -> f64 {
        self.mu_deg.to_radians().tan()
    }
    /// Plug acceleration g(sinθ − μ cosθ).
    pub fn accel(&self) -> f64 {
        let th = self.slope_deg.to_radians();
        G * (th.sin() - self.mu() * th.cos())
    }
    pub fn cap(&self) -> SavageHutterCap {
        SavageHutterCap {
            slope_deg: self.slope_deg,
            delta_deg: self.mu_deg,
            h0: 1.0,
            l0: 10.0,
            xi0: 15.0,
            radial: false,
        }
    }
    /// The scene at cell size `dx`: run until everything is at rest (≤ 200 s), H_min = 1e-4 m.
    /// Request a snapshot at `t_plug` for [`evaluate`](Self::evaluate).
    pub fn scene(&self, dx: f64, order: Order) -> Result<Scene, SyntheticError> {
        let dem = Synthetic::InclinedPlane {
            slope_deg: self.slope_deg,
            length_m: 100.0,
            runout_m: 150.0,
            width_m: 4.0,
            cell_m: dx,
            transition_radius_m: 30.0,
        }
        .build()?;
        let g = dem.geom.clone();
        let th = self.slope_deg.to_radians();
        let cap = self.cap();
        let mut release = vec![0.0; g.len()];
        for j in 0..g.nrows {
            for i in 0..g.ncols {
                let s = g.center(i, j).0 / th.cos();
                release[g.idx(i, j)] = cap.depth_with(s, 0.0, cap.l0, cap.xi0);
            }
        }
        let mut sc = scene_on(
            dem,
            release,
            Friction::Coulomb { mu: self.mu() },
            order,
            200.0,
        );
        sc.numerics.stop = StopRule::Deposited;
        sc.numerics.h_min_m = 1e-4;
        Ok(sc)
    }
    /// The plug check at the snapshot taken at `t_plug` (None without it) and the energy line.
    pub fn evaluate(&self, sc: &Scene, out: &Outcome) -> Option<BlockResult> {
        let th = self.slope_deg.to_radians();
        let cos = cos_field(&sc.dem);
        let (x0, z0) = centre_xz(&sc.dem, &sc.release_depth, &cos);
        let s: &Snapshot = out
            .snapshots
            .iter()
            .find(|s| (s.t_s - self.t_plug).abs() < 1e-9)?;
        let (x, _) = centre_xz(&sc.dem, &s.depth, &cos);
        let (mut m, mut mu) = (0.0, 0.0);
        for ((d, c), v) in s.depth.iter().zip(&cos).zip(&s.speed) {
            let w = d / c;
            m += w;
            mu += w * v;
        }
        let a = self.accel();
        let (xf, zf) = centre_xz(&sc.dem, &out.final_depth, &cos);
        Some(BlockResult {
            shift: (x - x0) / th.cos(),
            shift_exact: 0.5 * a * s.t_s * s.t_s,
            speed: mu / m,
            speed_exact: a * s.t_s,
            travel: xf - x0,
            reach: (z0 - zf) / self.mu(),
            tan_alpha: (z0 - zf) / (xf - x0),
        })
    }
}

/// Uniform granular flow: a strip of uniform depth `h` (m) and length `length` (m) on a plane
/// of `slope_deg`, the dry granular law (docs/MODEL.md §6 defaults) with flocculation, erosion and
/// deposition off, released from rest and run for `t_end` (s), one row across. Away from its
/// ends the strip stays uniform (no gradients) and its speed relaxes to the uniform-flow speed
/// of the law ([`GranularLaw::uniform_speed`]).
///
/// The rear rarefaction eats into the strip at c0 = √(g h cosθ) relative to the material; the
/// front, steep under the granular law, disturbs less. The speed is probed at the material
/// point `probe` (fraction of the mass counted from the rear), inside the uniform part.
///
/// [`GranularLaw::uniform_speed`]: crate::physics::granular::GranularLaw::uniform_speed
#[derive(Clone, Copy, Debug)]
pub struct UniformFlow {
    pub slope_deg: f64,
    pub h: f64,
    pub length: f64,
    pub t_end: f64,
    pub probe: f64,
}

impl UniformFlow {
    /// 30°, 2.5 m deep, 2000 m long, 80 s, probed at 60 % of the mass: the transient from rest
    /// (e-folding ≈ 6.5 s) has decayed to ~5e-6 of the speed; the rear rarefaction has reached
    /// c0 t ≈ 370 m (18 %) into the strip, the front's disturbance ~150 m (8 %).
    pub fn standard() -> Self {
        Self {
            slope_deg: 30.0,
            h: 2.5,
            length: 2000.0,
            t_end: 80.0,
            probe: 0.6,
        }
    }
    pub fn params(&self) -> GranularParams {
        GranularParams::default()
    }
    /// The law's uniform-flow speed at this slope and depth (c1 = 0).
    pub fn exact_speed(&self) -> f64 {
        self.params()
            .law()
            .uniform_speed(self.slope_deg.to_radians(), self.h, 0.0)
    }
    /// The scene at cell size `dx` along the slope; returns it and each column's ξ.
    pub fn scene(&self, dx: f64, order: Order) -> (Scene, Vec<f64>) {
        let u = self.exact_speed();
        let (len, h) = (self.length, self.h);
        let (mut sc, xis) = incline_scene(
            InclineGrid {
                slope_deg: self.slope_deg,
                xi_min: 0.0,
                xi_max: len + 1.2 * u * self.t_end + 100.0,
                dx_slope: dx,
                ny: 1,
            },
            move |xi| if xi < len { h } else { 0.0 },
            Friction::Granular(Box::new(Granular::from(self.params()))),
            order,
            self.t_end,
        );
        sc.snow.flocculation = false;
        sc.erosion.enabled = false;
        sc.deposition.enabled = Some(false);
        (sc, xis)
    }
    /// (depth, speed) at the probe: the first cell of the first row where the mass counted
    /// from the rear reaches `probe` of the total.
    pub fn at_probe(&self, depth: &[f64], speed: &[f64], nx: usize) -> (f64, f64) {
        let total: f64 = depth[..nx].iter().sum();
        let mut acc = 0.0;
        for i in 0..nx {
            acc += depth[i];
            if acc >= self.probe * total {
                return (depth[i], speed[i]);
            }
        }
        (f64::NAN, f64::NAN)
    }
}

/// A breach of what must hold for every run (see [`check_physical`]).
#[derive(Debug, thiserror::Error)]
pub enum PhysicalError {
    /// The volumes do not balance to round-off.
    #[error("mass budget error {rel_error:e}: {budget:?}")]
    MassBudget { rel_error: f64, budget: Budget },
    /// A depth or speed that is negative or not finite, in output field `field` at cell `cell`.
    #[error("{field}[{cell}] = {value}")]
    BadValue {
        field: &'static str,
        cell: usize,
        value: f64,
    },
}

/// What must hold for every run: mass balance to round-off (volumes are sums of O(10⁴) cell
/// values, so 1e-12 leaves three orders of margin over accumulated rounding) and finite,
/// non-negative depths and speeds in every output field and snapshot. Names the first breach.
pub fn check_physical(out: &Outcome) -> Result<(), PhysicalError> {
    let e = out.budget.rel_error();
    if !(e < 1e-12) {
        return Err(PhysicalError::MassBudget {
            rel_error: e,
            budget: out.budget.clone(),
        });
    }
    let mut fields: Vec<(&'static str, &[f64])> = vec![
        ("final_depth", &out.final_depth),
        ("peak_depth", &out.peak_depth),
        ("peak_speed", &out.peak_speed),
        ("final_speed", &out.final_speed),
        ("peak_pressure", &out.peak_pressure_kpa),
        ("eroded_depth", &out.eroded_depth),
    ];
    for s in &out.snapshots {
        fields.push(("snapshot depth", &s.depth));
        fields.push(("snapshot speed", &s.speed));
    }
    for (name, f) in fields {
        if let Some((c, v)) = f
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
        {
            return Err(PhysicalError::BadValue {
                field: name,
                cell: c,
                value: *v,
            });
        }
    }
    Ok(())
}
