//! Slope metric of a horizontal DEM grid, computed at the start of a run and, with
//! `numerics.live_metric`, refreshed around cells whose bed has moved (`live.rs`).
//!
//! The state lives on the horizontal grid: H is volume per unit *horizontal* area (so mass is
//! exactly Σ H·Δx² and fluxes are horizontal), q = H·v with v the horizontal velocity. The
//! slope-normal depth is h = H cosθ. For a plane inclined along one grid axis the Savage–Hutter
//! equations in slope-parallel coordinates transform exactly into
//!
//! ∂H/∂t + ∂(Hv)/∂x = 0,
//! ∂(Hv)/∂t + ∂(Hv²)/∂x + k H ∂(H + z̃)/∂x = −(friction),
//!
//! with a pressure coefficient k = g cos²θ cos²θ_x and a "stretched" bed z̃ whose jumps are
//! Δz̃ = Δz (1 + s_x²), s_x = ∂z/∂x (so that k ∂z̃/∂x = g cos²θ ∂z/∂x, the exact driving). Across
//! the slope (y on that plane) the same rule gives k = g cos²θ, again exact. We apply the rule per
//! face and per direction on any DEM: exact on planes aligned with the grid, and on a general
//! surface it keeps the two effects that matter at 30–45° (wave speed √(g h cosθ) along the
//! surface, driving g sinθ along the fall line) to within the cross term of the metric.
//! Cells keep their own k (`kx`, `ky`) for the well-balanced pressure correction; faces carry
//! k from the face slope.

use crate::physics::G;
use crate::terrain::{Raster, gradient};

/// Face kinds: both cells in the domain, or one side outside (open boundary).
pub const INTERIOR: u8 = 0;
pub const LEFT_INSIDE: u8 = 1;
pub const RIGHT_INSIDE: u8 = 2;
pub const OUTSIDE: u8 = 3;

/// Faces normal to one grid direction.
pub struct FaceSet {
    pub kind: Vec<u8>,
    /// Pressure coefficient k at the face (m/s²).
    pub k: Vec<f64>,
    /// Bed stretch factor 1 + s² (dimensionless).
    pub stretch: Vec<f64>,
}

pub struct Metric {
    pub nx: usize,
    pub ny: usize,
    pub dx: f64,
    pub valid: Vec<bool>,
    /// cos θ of each cell (full gradient).
    pub cos: Vec<f64>,
    pub zx: Vec<f64>,
    pub zy: Vec<f64>,
    /// tan θ = |∇z| of each cell (0 outside the domain), for the friction laws.
    pub tan: Vec<f64>,
    /// Cell pressure coefficients per direction (m/s²).
    pub kx: Vec<f64>,
    pub ky: Vec<f64>,
    /// x-faces: index j·(nx+1) + i, between cells (i−1, j) and (i, j).
    pub fx: FaceSet,
    /// y-faces: index j·nx + i, between cells (i, j−1) and (i, j).
    pub fy: FaceSet,
}

impl Metric {
    pub fn new(dem: &Raster<f64>) -> Self {
        let g = &dem.geom;
        let (nx, ny, dx) = (g.ncols, g.nrows, g.cell);
        let n = nx * ny;
        let face_set = |len: usize| FaceSet {
            kind: vec![OUTSIDE; len],
            k: vec![0.0; len],
            stretch: vec![1.0; len],
        };
        let mut m = Self {
            nx,
            ny,
            dx,
            valid: dem.data.iter().map(|z| z.is_finite()).collect(),
            cos: vec![1.0; n],
            zx: vec![0.0; n],
            zy: vec![0.0; n],
            tan: vec![0.0; n],
            kx: vec![G; n],
            ky: vec![G; n],
            fx: face_set((nx + 1) * ny),
            fy: face_set(nx * (ny + 1)),
        };
        for j in 0..ny {
            for i in 0..nx {
                m.set_cell(dem, i, j);
            }
        }
        for j in 0..ny {
            for i in 0..=nx {
                m.set_x_face(dem, i, j);
            }
        }
        for j in 0..=ny {
            for i in 0..nx {
                m.set_y_face(dem, i, j);
            }
        }
        m
    }

    /// Recomputes what depends on the elevation of cell (i, j) of `dem`: the cells of its 3×3
    /// block (their central-difference gradients reach it) and every face of that block.
    /// Returns the block's column and row ranges, for the caller's own per-cell fields.
    pub fn refresh_around(
        &mut self,
        dem: &Raster<f64>,
        i: usize,
        j: usize,
    ) -> (std::ops::Range<usize>, std::ops::Range<usize>) {
        let (i0, i1) = (i.saturating_sub(1), (i + 2).min(self.nx));
        let (j0, j1) = (j.saturating_sub(1), (j + 2).min(self.ny));
        for jj in j0..j1 {
            for ii in i0..i1 {
                self.set_cell(dem, ii, jj);
            }
        }
        for jj in j0..j1 {
            for ii in i0..=i1 {
                self.set_x_face(dem, ii, jj);
            }
        }
        for jj in j0..=j1 {
            for ii in i0..i1 {
                self.set_y_face(dem, ii, jj);
            }
        }
        (i0..i1, j0..j1)
    }

    /// cos θ, gradient, tan θ and the cell pressure coefficients of cell (i, j).
    fn set_cell(&mut self, dem: &Raster<f64>, i: usize, j: usize) {
        let c = j * self.nx + i;
        if !self.valid[c] {
            return;
        }
        let (gx, gy) = gradient(dem, i, j);
        let c2 = 1.0 / (1.0 + gx * gx + gy * gy);
        self.cos[c] = c2.sqrt();
        self.zx[c] = gx;
        self.zy[c] = gy;
        self.tan[c] = (gx.powi(2) + gy.powi(2)).sqrt();
        self.kx[c] = G * c2 / (1.0 + gx * gx);
        self.ky[c] = G * c2 / (1.0 + gy * gy);
    }

    /// Kind, k and stretch of the face between cells `a` and `b` (either may be off the grid),
    /// `cross` the gradient across the face's direction.
    fn face(&self, z: &[f64], a: Option<usize>, b: Option<usize>, cross: &[f64]) -> (u8, f64, f64) {
        let ina = a.is_some_and(|a| self.valid[a]);
        let inb = b.is_some_and(|b| self.valid[b]);
        match (ina, inb) {
            (true, true) => {
                let (a, b) = (a.unwrap_or(0), b.unwrap_or(0));
                let s = (z[b] - z[a]) / self.dx;
                let t = 0.5 * (cross[a] + cross[b]);
                let k = G / (1.0 + s * s + t * t) / (1.0 + s * s);
                (INTERIOR, k, 1.0 + s * s)
            }
            (true, false) => (LEFT_INSIDE, 0.0, 1.0),
            (false, true) => (RIGHT_INSIDE, 0.0, 1.0),
            (false, false) => (OUTSIDE, 0.0, 1.0),
        }
    }

    /// The x-face (i, j), between cells (i−1, j) and (i, j).
    fn set_x_face(&mut self, dem: &Raster<f64>, i: usize, j: usize) {
        let nx = self.nx;
        let a = (i > 0).then(|| j * nx + i - 1);
        let b = (i < nx).then(|| j * nx + i);
        let (kd, k, s) = self.face(&dem.data, a, b, &self.zy);
        let f = j * (nx + 1) + i;
        self.fx.kind[f] = kd;
        self.fx.k[f] = k;
        self.fx.stretch[f] = s;
    }

    /// The y-face (i, j), between cells (i, j−1) and (i, j).
    fn set_y_face(&mut self, dem: &Raster<f64>, i: usize, j: usize) {
        let nx = self.nx;
        let a = (j > 0).then(|| (j - 1) * nx + i);
        let b = (j < self.ny).then(|| j * nx + i);
        let (kd, k, s) = self.face(&dem.data, a, b, &self.zx);
        let f = j * nx + i;
        self.fy.kind[f] = kd;
        self.fy.k[f] = k;
        self.fy.stretch[f] = s;
    }

    /// Ratio of slope-parallel to horizontal speed for horizontal velocity (vx, vy) at cell c.
    #[inline]
    pub fn speed_ratio(&self, c: usize, vx: f64, vy: f64) -> f64 {
        let v2 = vx * vx + vy * vy;
        if v2 == 0.0 {
            return 1.0;
        }
        let vz = vx * self.zx[c] + vy * self.zy[c];
        (1.0 + vz * vz / v2).sqrt()
    }
}
