//! Slope metric of a horizontal DEM grid, computed at the start of a run and, with
//! `numerics.live_metric`, refreshed around cells whose bed has moved (`live.rs`).
//!
//! The state lives on the horizontal grid: H is volume per unit *horizontal* area (so mass is
//! exactly Σ H·Δx² and fluxes are horizontal), q = H·v with v the horizontal velocity. The
//! slope-normal depth is h = H cosθ. On a plane of gradient ∇z, in any orientation on the grid,
//! the Savage–Hutter equations in slope-parallel coordinates transform exactly into
//!
//! ∂H/∂t + ∇·(Hv) = 0,
//! ∂(Hv)/∂t + ∇·(Hv⊗v) + H K ∇(H + z̃) = −(friction),
//!
//! with the pressure tensor K = g c² (I − c² ∇z∇zᵀ), c² = cos²θ = 1/(1 + |∇z|²) (g cos⁴θ along
//! the fall line, g cos²θ across it) and a "stretched" bed ∇z̃ = (1 + |∇z|²) ∇z: ∇z is an
//! eigenvector of K (eigenvalue g c⁴), so K ∇z̃ = g c² ∇z, the exact driving. The solver applies
//! this per face and per cell on any DEM (docs/MODEL.md §7): a face carries the normal
//! coefficient K_nn = g c² (1 − c² s²) and the stretch 1 + s² + t² (s the gradient normal to the
//! face, t the mean tangential one) for the fluxes; a cell keeps k_xx, k_yy for the
//! well-balanced pressure correction and k_xy for the cross source −k_xy H ∂η̃/∂y (x-momentum),
//! −k_xy H ∂η̃/∂x (y-momentum) of `step::CellUpdate`, with η̃ = H + z̃ differenced as the
//! well-balancing does (so a lake at rest stays at rest). Exact on planes at any orientation;
//! on planes along a grid axis (k_xy = 0, t = 0 or Δz = 0 across) the bits of the
//! per-direction metric of before.

use crate::physics::G;
use crate::terrain::{Raster, central_difference, gradient};

/// Face kinds: both cells in the domain, or one side outside (open boundary).
pub const INTERIOR: u8 = 0;
pub const LEFT_INSIDE: u8 = 1;
pub const RIGHT_INSIDE: u8 = 2;
pub const OUTSIDE: u8 = 3;

/// Faces normal to one grid direction.
#[derive(Clone)]
pub struct FaceSet {
    pub kind: Vec<u8>,
    /// Normal pressure coefficient K_nn at the face (m/s²).
    pub k: Vec<f64>,
    /// Bed stretch factor 1 + s² + t² = 1/cos²θ at the face (dimensionless).
    pub stretch: Vec<f64>,
}

impl FaceSet {
    /// The kinds, pressure coefficients and stretch factors of faces `f`, to be written.
    fn slices_mut(&mut self, f: std::ops::Range<usize>) -> (&mut [u8], &mut [f64], &mut [f64]) {
        (
            &mut self.kind[f.clone()],
            &mut self.k[f.clone()],
            &mut self.stretch[f],
        )
    }
}

#[derive(Clone)]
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
    /// Cell pressure tensor K = g cos²θ (I − cos²θ ∇z∇zᵀ) (m/s²): its diagonal per direction
    /// and its cross coefficient.
    pub kx: Vec<f64>,
    pub ky: Vec<f64>,
    pub kxy: Vec<f64>,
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
        // Zeroed allocations (untouched pages until written): the row passes below write
        // every cell and face, invalid ones included, so each page is written once.
        let face_set = |len: usize| FaceSet {
            kind: vec![0; len],
            k: vec![0.0; len],
            stretch: vec![0.0; len],
        };
        let mut m = Self {
            nx,
            ny,
            dx,
            valid: dem.data.iter().map(|z| z.is_finite()).collect(),
            cos: vec![0.0; n],
            zx: vec![0.0; n],
            zy: vec![0.0; n],
            tan: vec![0.0; n],
            kx: vec![0.0; n],
            ky: vec![0.0; n],
            kxy: vec![0.0; n],
            fx: face_set((nx + 1) * ny),
            fy: face_set(nx * (ny + 1)),
        };
        // Row by row over contiguous slices, the per-cell and per-face definitions below
        // (`set_cell`, `face`) written as selects so that the loops vectorise: the same
        // arithmetic, so the same bits (`tests::rows_give_the_per_cell_metric_bit_for_bit`). A
        // run's set-up over a large grid around a small flow was mostly this.
        for j in 0..ny {
            m.cells_row(dem, j);
        }
        for j in 0..ny {
            m.x_faces_row(dem, j);
        }
        for j in 0..=ny {
            if j == 0 || j == ny {
                for i in 0..nx {
                    m.set_y_face(dem, i, j);
                }
            } else {
                m.y_faces_row(dem, j);
            }
        }
        m
    }

    /// `set_cell` for every cell of row j.
    fn cells_row(&mut self, dem: &Raster<f64>, j: usize) {
        let (nx, ny, dx) = (self.nx, self.ny, self.dx);
        let r = j * nx..(j + 1) * nx;
        let z = &dem.data[r.clone()];
        let below = (j > 0).then(|| &dem.data[r.start - nx..r.start]);
        let above = (j + 1 < ny).then(|| &dem.data[r.end..r.end + nx]);
        let valid = &self.valid[r.clone()];
        let cos = &mut self.cos[r.clone()];
        let zx = &mut self.zx[r.clone()];
        let zy = &mut self.zy[r.clone()];
        let tan = &mut self.tan[r.clone()];
        let kx = &mut self.kx[r.clone()];
        let ky = &mut self.ky[r.clone()];
        let kxy = &mut self.kxy[r];
        let none = f64::NAN;
        for i in 0..nx {
            let c = z[i];
            let xm = if i > 0 { z[i - 1] } else { none };
            let xp = if i + 1 < nx { z[i + 1] } else { none };
            let ym = below.map_or(none, |b| b[i]);
            let yp = above.map_or(none, |a| a[i]);
            let gx = central_difference(xm, c, xp, dx);
            let gy = central_difference(ym, c, yp, dx);
            let cc = CellMetric::of(gx, gy);
            // Outside the domain: a flat cell (what `set_cell` leaves there).
            let v = valid[i];
            cos[i] = if v { cc.cos } else { 1.0 };
            zx[i] = if v { gx } else { 0.0 };
            zy[i] = if v { gy } else { 0.0 };
            tan[i] = if v { cc.tan } else { 0.0 };
            kx[i] = if v { cc.kx } else { G };
            ky[i] = if v { cc.ky } else { G };
            kxy[i] = if v { cc.kxy } else { 0.0 };
        }
    }

    /// `set_x_face` for every x-face of row j: the two edge faces one by one, the interior
    /// ones over slices.
    fn x_faces_row(&mut self, dem: &Raster<f64>, j: usize) {
        let nx = self.nx;
        self.set_x_face(dem, 0, j);
        self.set_x_face(dem, nx, j);
        if nx < 2 {
            return;
        }
        let c = j * nx..(j + 1) * nx;
        let f = j * (nx + 1) + 1..j * (nx + 1) + nx;
        let (z, valid, cross) = (&dem.data[c.clone()], &self.valid[c.clone()], &self.zy[c]);
        let (kind, k, stretch) = self.fx.slices_mut(f);
        interior_faces(
            (&z[..nx - 1], &valid[..nx - 1], &cross[..nx - 1]),
            (&z[1..], &valid[1..], &cross[1..]),
            self.dx,
            kind,
            k,
            stretch,
        );
    }

    /// `set_y_face` for every y-face of face row j, 0 < j < ny.
    fn y_faces_row(&mut self, dem: &Raster<f64>, j: usize) {
        let nx = self.nx;
        let (a, b) = ((j - 1) * nx..j * nx, j * nx..(j + 1) * nx);
        let f = j * nx..(j + 1) * nx;
        let (za, va, ca) = (&dem.data[a.clone()], &self.valid[a.clone()], &self.zx[a]);
        let (zb, vb, cb) = (&dem.data[b.clone()], &self.valid[b.clone()], &self.zx[b]);
        let (kind, k, stretch) = self.fy.slices_mut(f);
        interior_faces((za, va, ca), (zb, vb, cb), self.dx, kind, k, stretch);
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
        let cc = CellMetric::of(gx, gy);
        self.cos[c] = cc.cos;
        self.zx[c] = gx;
        self.zy[c] = gy;
        self.tan[c] = cc.tan;
        self.kx[c] = cc.kx;
        self.ky[c] = cc.ky;
        self.kxy[c] = cc.kxy;
    }

    /// Kind, k and stretch of the face between cells `a` and `b` (either may be off the grid),
    /// `cross` the gradient across the face's direction.
    fn face(&self, z: &[f64], a: Option<usize>, b: Option<usize>, cross: &[f64]) -> (u8, f64, f64) {
        let ina = a.is_some_and(|a| self.valid[a]);
        let inb = b.is_some_and(|b| self.valid[b]);
        match (ina, inb) {
            (true, true) => {
                let (a, b) = (a.unwrap_or(0), b.unwrap_or(0));
                let (k, stretch) = face_coeffs(z[a], z[b], cross[a], cross[b], self.dx);
                (INTERIOR, k, stretch)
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

/// What the metric keeps of a cell with gradient (gx, gy): cos θ, tan θ = |∇z| and the
/// pressure tensor K = g c² (I − c² ∇z∇zᵀ), c² = cos²θ = 1/(1 + gx² + gy²) (m/s²):
/// k_xx = g c² (1 − c² gx²), k_yy = g c² (1 − c² gy²), k_xy = −g c⁴ gx gy. One definition for
/// the per-cell refresh and the row passes of `Metric::new`.
struct CellMetric {
    cos: f64,
    tan: f64,
    kx: f64,
    ky: f64,
    kxy: f64,
}

impl CellMetric {
    #[inline(always)]
    fn of(gx: f64, gy: f64) -> Self {
        let q = 1.0 + gx * gx + gy * gy;
        let c2 = 1.0 / q;
        // 1 − c² gx² = (1 + gy²)/q, written as a division by q/(1 + gy²): on a plane along a
        // grid axis (gy = 0 or gx = 0) that quotient is 1 + gx² or 1 exactly, so such planes
        // keep the bits of the per-direction metric of before, g c²/(1 + gx²).
        Self {
            cos: c2.sqrt(),
            tan: (gx.powi(2) + gy.powi(2)).sqrt(),
            kx: G * c2 / (q / (1.0 + gy * gy)),
            ky: G * c2 / (q / (1.0 + gx * gx)),
            kxy: -(G * c2 * c2 * gx * gy),
        }
    }
}

/// The face-normal pressure coefficient K_nn and the bed stretch of an interior face between
/// cells of elevation `za` and `zb` with gradients `ca`, `cb` across the face's direction:
/// s = Δz/Δx normal to the face, t the mean tangential gradient, q = 1 + s² + t² = 1/cos²θ,
/// K_nn = g c² (1 − c² s²) = g (1 + t²)/q², stretch q (isotropic: ∇z is an eigenvector of K,
/// K ∇z = g c⁴ ∇z, so K q ∇z = g c² ∇z is the exact driving).
#[inline(always)]
fn face_coeffs(za: f64, zb: f64, ca: f64, cb: f64, dx: f64) -> (f64, f64) {
    let s = (zb - za) / dx;
    let t = 0.5 * (ca + cb);
    let q = 1.0 + s * s + t * t;
    // As in `CellMetric::of`: q/(1 + t²) is 1 + s² or 1 exactly where t = 0 or s = 0.
    (G / q / (q / (1.0 + t * t)), q)
}

/// `Metric::face` for faces between the cells of slices `a` and `b` (elevation, validity,
/// gradient across the faces' direction), face by face.
#[inline(always)]
fn interior_faces(
    (za, va, ca): (&[f64], &[bool], &[f64]),
    (zb, vb, cb): (&[f64], &[bool], &[f64]),
    dx: f64,
    kind: &mut [u8],
    k: &mut [f64],
    stretch: &mut [f64],
) {
    let n = kind.len();
    let (za, va, ca, zb, vb, cb) = (&za[..n], &va[..n], &ca[..n], &zb[..n], &vb[..n], &cb[..n]);
    let (k, stretch) = (&mut k[..n], &mut stretch[..n]);
    for i in 0..n {
        let (ina, inb) = (va[i], vb[i]);
        let (kf, sf) = face_coeffs(za[i], zb[i], ca[i], cb[i], dx);
        let both = ina && inb;
        kind[i] = if both {
            INTERIOR
        } else if ina {
            LEFT_INSIDE
        } else if inb {
            RIGHT_INSIDE
        } else {
            OUTSIDE
        };
        k[i] = if both { kf } else { 0.0 };
        stretch[i] = if both { sf } else { 1.0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::GridGeom;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// The metric by the per-cell and per-face definitions, one at a time.
    fn per_cell(dem: &Raster<f64>) -> Metric {
        let mut m = Metric::new(dem);
        let (nx, ny) = (m.nx, m.ny);
        m.cos.fill(1.0);
        m.zx.fill(0.0);
        m.zy.fill(0.0);
        m.tan.fill(0.0);
        m.kx.fill(G);
        m.ky.fill(G);
        m.kxy.fill(0.0);
        for fs in [&mut m.fx, &mut m.fy] {
            fs.kind.fill(OUTSIDE);
            fs.k.fill(0.0);
            fs.stretch.fill(1.0);
        }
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

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn rows_give_the_per_cell_metric_bit_for_bit() {
        // A rough bed with NODATA holes, a NODATA edge column and single-cell strips, from a
        // fixed pseudo-random sequence: every case of the one-sided differences and face kinds.
        let mut rng = StdRng::seed_from_u64(2026);
        let mut next = move || rng.random::<f64>();
        for (nx, ny) in [(17, 11), (1, 6), (7, 1), (2, 2)] {
            let mut dem = Raster::filled(GridGeom::new(nx, ny, 0.0, 0.0, 2.5), 0.0);
            for j in 0..ny {
                for i in 0..nx {
                    let z = if next() < 0.15 || (i == nx - 1 && nx > 3) {
                        f64::NAN
                    } else {
                        100.0 * next() - 30.0 * i as f64
                    };
                    dem.set(i, j, z);
                }
            }
            let (rows, one) = (Metric::new(&dem), per_cell(&dem));
            assert_eq!(rows.valid, one.valid);
            for (a, b) in [
                (&rows.cos, &one.cos),
                (&rows.zx, &one.zx),
                (&rows.zy, &one.zy),
                (&rows.tan, &one.tan),
                (&rows.kx, &one.kx),
                (&rows.ky, &one.ky),
                (&rows.kxy, &one.kxy),
            ] {
                assert_eq!(bits(a), bits(b), "{nx}×{ny}");
            }
            for (a, b) in [(&rows.fx, &one.fx), (&rows.fy, &one.fy)] {
                assert_eq!(a.kind, b.kind, "{nx}×{ny}");
                assert_eq!(bits(&a.k), bits(&b.k), "{nx}×{ny}");
                assert_eq!(bits(&a.stretch), bits(&b.stretch), "{nx}×{ny}");
            }
            assert!(one.fx.kind.contains(&INTERIOR) || nx < 2);
        }
    }
}
