//! Grid geometry, rasters and synthetic terrains. Knows nothing of files.
//!
//! Convention: a raster is stored row-major with **row 0 at the south** (y increasing with the
//! row index), so that `x = x_min + (i + 0.5)·cell` and `y = y_min + (j + 0.5)·cell` for cell
//! `(i, j)`. The I/O layer flips rows to and from the north-up order of ESRI ASCII and GeoTIFF.

use serde::{Deserialize, Serialize};

mod outline;
pub use outline::trace_mask;

/// Where a raster lies: shape, lower-left corner, square cell size, and the CRS as WKT text.
#[derive(Clone, Debug, PartialEq)]
pub struct GridGeom {
    /// Number of columns (x direction).
    pub ncols: usize,
    /// Number of rows (y direction).
    pub nrows: usize,
    /// x of the lower-left corner of the lower-left cell (m).
    pub x_min: f64,
    /// y of the lower-left corner of the lower-left cell (m).
    pub y_min: f64,
    /// Cell size (m), equal in x and y.
    pub cell: f64,
    /// Coordinate reference system as WKT (from a `.prj` or GeoTIFF keys), if known.
    pub crs_wkt: Option<String>,
}

impl GridGeom {
    pub fn new(ncols: usize, nrows: usize, x_min: f64, y_min: f64, cell: f64) -> Self {
        Self {
            ncols,
            nrows,
            x_min,
            y_min,
            cell,
            crs_wkt: None,
        }
    }
    pub fn len(&self) -> usize {
        self.ncols * self.nrows
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    #[inline]
    pub fn idx(&self, i: usize, j: usize) -> usize {
        j * self.ncols + i
    }
    /// Cell centre (m).
    #[inline]
    pub fn center(&self, i: usize, j: usize) -> (f64, f64) {
        (
            self.x_min + (i as f64 + 0.5) * self.cell,
            self.y_min + (j as f64 + 0.5) * self.cell,
        )
    }
    pub fn x_max(&self) -> f64 {
        self.x_min + self.ncols as f64 * self.cell
    }
    pub fn y_max(&self) -> f64 {
        self.y_min + self.nrows as f64 * self.cell
    }
    /// Cell containing the point, if inside the grid.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let fi = ((x - self.x_min) / self.cell).floor();
        let fj = ((y - self.y_min) / self.cell).floor();
        if fi < 0.0 || fj < 0.0 || fi >= self.ncols as f64 || fj >= self.nrows as f64 {
            return None;
        }
        Some((fi as usize, fj as usize))
    }
    /// Area of one cell in horizontal projection (m²).
    pub fn cell_area(&self) -> f64 {
        self.cell * self.cell
    }
    /// Same shape, origin and cell size (CRS not compared).
    pub fn same_grid(&self, o: &GridGeom) -> bool {
        self.ncols == o.ncols
            && self.nrows == o.nrows
            && (self.x_min - o.x_min).abs() <= 1e-6 * self.cell
            && (self.y_min - o.y_min).abs() <= 1e-6 * self.cell
            && (self.cell - o.cell).abs() <= 1e-9 * self.cell
    }
}

/// A field on a grid. NODATA cells are `NaN` for `f64` rasters read from files.
#[derive(Clone, Debug)]
pub struct Raster<T> {
    pub geom: GridGeom,
    pub data: Vec<T>,
}

impl<T: Copy> Raster<T> {
    pub fn filled(geom: GridGeom, v: T) -> Self {
        let n = geom.len();
        Self {
            geom,
            data: vec![v; n],
        }
    }
    #[inline]
    pub fn get(&self, i: usize, j: usize) -> T {
        self.data[self.geom.idx(i, j)]
    }
    #[inline]
    pub fn set(&mut self, i: usize, j: usize, v: T) {
        let k = self.geom.idx(i, j);
        self.data[k] = v;
    }
}

impl Raster<f64> {
    /// Largest finite value, or `None` if there is none.
    pub fn max_finite(&self) -> Option<f64> {
        self.data
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .reduce(f64::max)
    }
    pub fn min_finite(&self) -> Option<f64> {
        self.data
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .reduce(f64::min)
    }
}

/// Synthetic terrains for verification and examples. All are functions z(x, y) sampled at cell
/// centres; x runs down the path, y across it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Synthetic {
    /// A plane inclined at `slope_deg` (descending with x) for `length_m`, then flat ground for
    /// `runout_m`, joined by a circular transition of radius `transition_radius_m` (0: a kink).
    InclinedPlane {
        slope_deg: f64,
        length_m: f64,
        runout_m: f64,
        width_m: f64,
        cell_m: f64,
        #[serde(default)]
        transition_radius_m: f64,
    },
    /// The "hockey stick": a parabolic long profile z = z0·(1 − x/L)² for x < L (steep at the top,
    /// flattening out), flat beyond, with a parabolic cross-section of depth `channel_depth_m`
    /// over `channel_width_m`.
    ParabolicChannel {
        drop_m: f64,
        length_m: f64,
        runout_m: f64,
        width_m: f64,
        channel_width_m: f64,
        channel_depth_m: f64,
        cell_m: f64,
    },
    /// A radially symmetric bowl z = depth·(r/R)², flat-topped beyond R (tests symmetry and
    /// oscillation).
    Bowl {
        radius_m: f64,
        depth_m: f64,
        size_m: f64,
        cell_m: f64,
    },
    /// A path built from straight segments of the long profile (each `length_m` measured
    /// along the slope at `slope_deg`), joined smoothly over `transition_m` of horizontal
    /// distance, starting at `top_elevation_m`, with a parabolic channel `channel_width_m` wide
    /// and `channel_depth_m` deep along it. For analog terrains built from a description.
    Profile {
        top_elevation_m: f64,
        segments: Vec<ProfileSegment>,
        transition_m: f64,
        width_m: f64,
        channel_width_m: f64,
        channel_depth_m: f64,
        cell_m: f64,
    },
}

/// One straight reach of a `Profile` terrain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileSegment {
    /// Length along the slope (m).
    pub length_m: f64,
    /// Inclination (degrees, ≥ 0, descending with x).
    pub slope_deg: f64,
}

/// Error of synthetic terrain parameters.
#[derive(Debug, thiserror::Error)]
#[error("synthetic terrain: {0}")]
pub struct SyntheticError(pub String);

impl Synthetic {
    /// The grid size (ncols, nrows) [`Synthetic::build`] will allocate, computed without
    /// allocating, so that a caller can refuse a grid too large for memory first; None when
    /// the values are invalid (`build` then says which).
    pub fn dims(&self) -> Option<(usize, usize)> {
        let (len_x, len_y, cell) = match *self {
            Synthetic::InclinedPlane {
                slope_deg,
                length_m,
                runout_m,
                width_m,
                cell_m,
                ..
            } => (
                length_m * slope_deg.to_radians().cos() + runout_m,
                width_m,
                cell_m,
            ),
            Synthetic::ParabolicChannel {
                length_m,
                runout_m,
                width_m,
                cell_m,
                ..
            } => (length_m + runout_m, width_m, cell_m),
            Synthetic::Bowl { size_m, cell_m, .. } => (size_m, size_m, cell_m),
            Synthetic::Profile {
                ref segments,
                width_m,
                cell_m,
                ..
            } => (
                segments
                    .iter()
                    .map(|s| s.length_m * s.slope_deg.to_radians().cos())
                    .sum(),
                width_m,
                cell_m,
            ),
        };
        let n = |len: f64| {
            let v = (len / cell).round().max(1.0);
            // `as` saturates: a grid beyond usize is reported as usize::MAX cells.
            v.is_finite().then_some(v as usize)
        };
        if !(cell.is_finite() && cell > 0.0) {
            return None;
        }
        Some((n(len_x)?, n(len_y)?))
    }

    /// Sample the terrain on its own grid (origin at 0, 0; y centred on 0).
    pub fn build(&self) -> Result<Raster<f64>, SyntheticError> {
        match *self {
            Synthetic::InclinedPlane {
                slope_deg,
                length_m,
                runout_m,
                width_m,
                cell_m,
                transition_radius_m,
            } => inclined_plane(
                slope_deg,
                length_m,
                runout_m,
                width_m,
                cell_m,
                transition_radius_m,
            ),
            Synthetic::ParabolicChannel {
                drop_m,
                length_m,
                runout_m,
                width_m,
                channel_width_m,
                channel_depth_m,
                cell_m,
            } => parabolic_channel(
                drop_m,
                length_m,
                runout_m,
                width_m,
                channel_width_m,
                channel_depth_m,
                cell_m,
            ),
            Synthetic::Bowl {
                radius_m,
                depth_m,
                size_m,
                cell_m,
            } => bowl(radius_m, depth_m, size_m, cell_m),
            Synthetic::Profile {
                top_elevation_m,
                ref segments,
                transition_m,
                width_m,
                channel_width_m,
                channel_depth_m,
                cell_m,
            } => profile(
                top_elevation_m,
                segments,
                transition_m,
                width_m,
                channel_width_m,
                channel_depth_m,
                cell_m,
            ),
        }
    }
}

/// Refuses a length that is not a positive number of metres.
fn positive_m(name: &str, v: f64) -> Result<(), SyntheticError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(SyntheticError(format!(
            "`{name}` must be a positive number of metres, got {v}"
        )))
    }
}

/// [`Synthetic::InclinedPlane`].
fn inclined_plane(
    slope_deg: f64,
    length_m: f64,
    runout_m: f64,
    width_m: f64,
    cell_m: f64,
    transition_radius_m: f64,
) -> Result<Raster<f64>, SyntheticError> {
    if !(slope_deg > 0.0 && slope_deg < 80.0) {
        return Err(SyntheticError(format!(
            "`slope_deg` must be in (0, 80), got {slope_deg}"
        )));
    }
    positive_m("length_m", length_m)?;
    positive_m("width_m", width_m)?;
    positive_m("cell_m", cell_m)?;
    if !(runout_m >= 0.0) || !(transition_radius_m >= 0.0) {
        return Err(SyntheticError(
            "`runout_m` and `transition_radius_m` must be ≥ 0".into(),
        ));
    }
    let t = slope_deg.to_radians().tan();
    let th = slope_deg.to_radians();
    // Horizontal extent of the slope; the circular fillet is tangent to both lines.
    let lx = length_m * th.cos();
    let r = transition_radius_m;
    let half = r * (th / 2.0).tan(); // tangent length of the fillet
    let drop = lx * t;
    let geom = grid(lx + runout_m, width_m, cell_m, false);
    Ok(sample(geom, |x, _y| {
        // Piecewise: plane z = drop − t·x until the fillet, flat 0 after.
        let xa = lx - half * th.cos();
        let xb = lx + half;
        if r > 0.0 && x > xa && x < xb {
            // Circle centre at (xb, r); z = r − sqrt(r² − (x − xb)²).
            let dx = x - xb;
            r - (r * r - dx * dx).max(0.0).sqrt()
        } else if x <= lx {
            drop - t * x
        } else {
            0.0
        }
    }))
}

/// [`Synthetic::ParabolicChannel`].
fn parabolic_channel(
    drop_m: f64,
    length_m: f64,
    runout_m: f64,
    width_m: f64,
    channel_width_m: f64,
    channel_depth_m: f64,
    cell_m: f64,
) -> Result<Raster<f64>, SyntheticError> {
    positive_m("drop_m", drop_m)?;
    positive_m("length_m", length_m)?;
    positive_m("width_m", width_m)?;
    positive_m("cell_m", cell_m)?;
    positive_m("channel_width_m", channel_width_m)?;
    if !(channel_depth_m >= 0.0) || !(runout_m >= 0.0) {
        return Err(SyntheticError(
            "`channel_depth_m` and `runout_m` must be ≥ 0".into(),
        ));
    }
    let geom = grid(length_m + runout_m, width_m, cell_m, false);
    let half_w = channel_width_m / 2.0;
    Ok(sample(geom, |x, y| {
        let s = (1.0 - x / length_m).max(0.0);
        let along = drop_m * s * s;
        let q = (y / half_w).clamp(-1.0, 1.0);
        // The channel fades out on the runout so the deposit can spread.
        let fade = s.max(0.0).sqrt();
        along + channel_depth_m * fade * (q * q - 1.0)
    }))
}

/// [`Synthetic::Bowl`].
fn bowl(
    radius_m: f64,
    depth_m: f64,
    size_m: f64,
    cell_m: f64,
) -> Result<Raster<f64>, SyntheticError> {
    positive_m("radius_m", radius_m)?;
    positive_m("depth_m", depth_m)?;
    positive_m("size_m", size_m)?;
    positive_m("cell_m", cell_m)?;
    let geom = grid(size_m, size_m, cell_m, true);
    Ok(sample(geom, |x, y| {
        let r = (x * x + y * y).sqrt().min(radius_m) / radius_m;
        depth_m * r * r
    }))
}

/// [`Synthetic::Profile`].
fn profile(
    top_elevation_m: f64,
    segments: &[ProfileSegment],
    transition_m: f64,
    width_m: f64,
    channel_width_m: f64,
    channel_depth_m: f64,
    cell_m: f64,
) -> Result<Raster<f64>, SyntheticError> {
    positive_m("width_m", width_m)?;
    positive_m("cell_m", cell_m)?;
    positive_m("channel_width_m", channel_width_m)?;
    if !(channel_depth_m >= 0.0 && transition_m >= 0.0 && top_elevation_m.is_finite()) {
        return Err(SyntheticError(
            "`channel_depth_m` and `transition_m` must be ≥ 0".into(),
        ));
    }
    if segments.is_empty() {
        return Err(SyntheticError(
            "`segments` must list at least one reach".into(),
        ));
    }
    let pts = profile_breaks(top_elevation_m, segments)?;
    let lx = pts[pts.len() - 1].0;
    let geom = grid(lx, width_m, cell_m, false);
    let half_w = channel_width_m / 2.0;
    let zline = |x: f64| -> f64 {
        let k = pts.partition_point(|p| p.0 <= x).clamp(1, pts.len() - 1);
        let ((xa, za), (xb, zb)) = (pts[k - 1], pts[k]);
        za + (zb - za) * ((x - xa) / (xb - xa)).clamp(0.0, 1.0)
    };
    // Smooth the kinks by averaging the polyline over a window of `transition_m`:
    // a parabolic fillet between reaches, exact slopes away from them.
    let w = transition_m;
    let n_avg = 16;
    Ok(sample(geom, |x, y| {
        let along = if w > 0.0 {
            (0..n_avg)
                .map(|m| zline(x + w * ((m as f64 + 0.5) / n_avg as f64 - 0.5)))
                .sum::<f64>()
                / n_avg as f64
        } else {
            zline(x)
        };
        let q = (y / half_w).clamp(-1.0, 1.0);
        along + channel_depth_m * (q * q - 1.0)
    }))
}

/// Break points (horizontal x, z) of a profile's long profile, checking each segment.
fn profile_breaks(
    top_elevation_m: f64,
    segments: &[ProfileSegment],
) -> Result<Vec<(f64, f64)>, SyntheticError> {
    let mut pts = vec![(0.0, top_elevation_m)];
    for (k, sg) in segments.iter().enumerate() {
        if !(sg.length_m > 0.0 && sg.slope_deg >= 0.0 && sg.slope_deg < 80.0) {
            return Err(SyntheticError(format!(
                "segment {k}: length_m must be > 0 and slope_deg in [0, 80), got {} m at {}°",
                sg.length_m, sg.slope_deg
            )));
        }
        let th = sg.slope_deg.to_radians();
        let (x0, z0) = pts[pts.len() - 1];
        pts.push((x0 + sg.length_m * th.cos(), z0 - sg.length_m * th.sin()));
    }
    Ok(pts)
}

fn grid(len_x: f64, len_y: f64, cell: f64, centre_x: bool) -> GridGeom {
    let ncols = (len_x / cell).round().max(1.0) as usize;
    let nrows = (len_y / cell).round().max(1.0) as usize;
    let x_min = if centre_x {
        -(ncols as f64) * cell / 2.0
    } else {
        0.0
    };
    GridGeom::new(ncols, nrows, x_min, -(nrows as f64) * cell / 2.0, cell)
}

fn sample(geom: GridGeom, f: impl Fn(f64, f64) -> f64) -> Raster<f64> {
    let mut r = Raster::filled(geom.clone(), 0.0);
    for j in 0..geom.nrows {
        for i in 0..geom.ncols {
            let (x, y) = geom.center(i, j);
            r.set(i, j, f(x, y));
        }
    }
    r
}

/// Polygons in map coordinates: each is a list of rings, the first the outer boundary, the
/// others holes. Rings need not be closed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Polygon {
    pub rings: Vec<Vec<(f64, f64)>>,
}

/// Rings longer than this are not checked for self-intersection (the test is quadratic).
pub const MAX_CHECKED_RING: usize = 4000;

impl Polygon {
    /// A point where a ring crosses itself (two non-adjacent edges intersect), if any; rings
    /// longer than [`MAX_CHECKED_RING`] vertices are not checked.
    pub fn self_intersection(&self) -> Option<(f64, f64)> {
        for ring in &self.rings {
            let mut r: &[(f64, f64)] = ring;
            if r.len() > 1 && r[0] == r[r.len() - 1] {
                r = &r[..r.len() - 1];
            }
            let n = r.len();
            if !(4..=MAX_CHECKED_RING).contains(&n) {
                continue;
            }
            for a in 0..n {
                let (p, q) = (r[a], r[(a + 1) % n]);
                for b in a + 2..n {
                    if a == 0 && b == n - 1 {
                        continue; // the closing edge shares vertex 0 with edge 0
                    }
                    let (u, v) = (r[b], r[(b + 1) % n]);
                    if let Some(x) = segment_crossing(p, q, u, v) {
                        return Some(x);
                    }
                }
            }
        }
        None
    }

    /// Even–odd point-in-polygon test over all rings (holes subtract).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let mut inside = false;
        for ring in &self.rings {
            let n = ring.len();
            if n < 3 {
                continue;
            }
            let mut k = n - 1;
            for m in 0..n {
                let (xi, yi) = ring[m];
                let (xk, yk) = ring[k];
                if (yi > y) != (yk > y) && x < (xk - xi) * (y - yi) / (yk - yi) + xi {
                    inside = !inside;
                }
                k = m;
            }
        }
        inside
    }
    /// Signed area of the outer ring minus holes (m²), by the shoelace formula.
    pub fn area(&self) -> f64 {
        let ring_area = |r: &Vec<(f64, f64)>| {
            let n = r.len();
            let mut a = 0.0;
            for m in 0..n {
                let (x0, y0) = r[m];
                let (x1, y1) = r[(m + 1) % n];
                a += x0 * y1 - x1 * y0;
            }
            (a / 2.0).abs()
        };
        let mut it = self.rings.iter();
        let outer = it.next().map(ring_area).unwrap_or(0.0);
        outer - it.map(ring_area).sum::<f64>()
    }
    pub fn bbox(&self) -> Option<(f64, f64, f64, f64)> {
        let mut b: Option<(f64, f64, f64, f64)> = None;
        for &(x, y) in self.rings.iter().flatten() {
            b = Some(match b {
                None => (x, y, x, y),
                Some((a, c, d, e)) => (a.min(x), c.min(y), d.max(x), e.max(y)),
            });
        }
        b
    }
}

/// Cells whose centre lies inside any of the polygons, as a mask.
pub fn rasterize(geom: &GridGeom, polys: &[Polygon]) -> Vec<bool> {
    let mut mask = vec![false; geom.len()];
    for p in polys {
        let Some((x0, y0, x1, y1)) = p.bbox() else {
            continue;
        };
        let i0 = (((x0 - geom.x_min) / geom.cell).floor().max(0.0) as usize).min(geom.ncols);
        let i1 = (((x1 - geom.x_min) / geom.cell).ceil().max(0.0) as usize).min(geom.ncols);
        let j0 = (((y0 - geom.y_min) / geom.cell).floor().max(0.0) as usize).min(geom.nrows);
        let j1 = (((y1 - geom.y_min) / geom.cell).ceil().max(0.0) as usize).min(geom.nrows);
        for j in j0..j1 {
            for i in i0..i1 {
                let (x, y) = geom.center(i, j);
                if p.contains(x, y) {
                    mask[geom.idx(i, j)] = true;
                }
            }
        }
    }
    mask
}

/// A polyline in map coordinates (a thalweg, an inflow line).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Polyline {
    pub points: Vec<(f64, f64)>,
}

impl Polyline {
    pub fn length(&self) -> f64 {
        self.points
            .windows(2)
            .map(|w| ((w[1].0 - w[0].0).powi(2) + (w[1].1 - w[0].1).powi(2)).sqrt())
            .sum()
    }
    /// Projects a point onto the line: (distance along the line from its start, distance off it).
    /// `project(x, y)` where the point lies within `max_d` of the line, else `None`; the same
    /// (s, d) bit for bit, faster: a segment whose bounding box is farther than the nearest
    /// distance found so far (or than `max_d`) cannot be the nearest and is not projected on.
    pub fn project_within(&self, x: f64, y: f64, max_d: f64) -> Option<(f64, f64)> {
        let mut best = (0.0, f64::INFINITY);
        let mut s0 = 0.0;
        for w in self.points.windows(2) {
            let seg = Segment::new(w[0], w[1], s0);
            seg.offer(x, y, max_d, &mut best);
            s0 += seg.l;
        }
        (best.1 <= max_d).then_some(best)
    }

    /// The line's segments, measured once, for projecting many points (`Segments`).
    pub fn segments(&self) -> Segments {
        let mut s0 = 0.0;
        let segs = self
            .points
            .windows(2)
            .map(|w| {
                let seg = Segment::new(w[0], w[1], s0);
                s0 += seg.l;
                seg
            })
            .collect();
        Segments { segs }
    }

    /// Position along the line (m from its start) of the nearest point to (x, y), and the
    /// distance to it.
    pub fn project(&self, x: f64, y: f64) -> (f64, f64) {
        self.project_within(x, y, f64::INFINITY)
            .unwrap_or((0.0, f64::INFINITY))
    }

    /// The point `s_m` metres along the line from its start, `s_m` clamped to [0, length];
    /// `None` for a line of fewer than two points.
    pub fn point_at(&self, s_m: f64) -> Option<(f64, f64)> {
        if self.points.len() < 2 {
            return None;
        }
        let mut left = s_m.max(0.0);
        for w in self.points.windows(2) {
            let ((ax, ay), (bx, by)) = (w[0], w[1]);
            let l = ((bx - ax).powi(2) + (by - ay).powi(2)).sqrt();
            if left <= l && l > 0.0 {
                let t = left / l;
                return Some((ax + t * (bx - ax), ay + t * (by - ay)));
            }
            left -= l;
        }
        self.points.last().copied()
    }
}

/// The crest of a dam along its line.
#[derive(Clone, Copy, Debug)]
pub enum Crest<'a> {
    /// Crest elevation (m a.s.l.) at each vertex of the line, linear in between (a 3-D line).
    Elevation(&'a [f64]),
    /// Crest height (m) above the ground under the line.
    Height(f64),
}

/// The nearest point of a polyline to (x, y): segment index, parameter t in [0, 1] on it, and
/// the distance.
fn nearest_on_line(line: &Polyline, x: f64, y: f64) -> (usize, f64, f64) {
    let mut best = (0, 0.0, f64::INFINITY);
    for (k, w) in line.points.windows(2).enumerate() {
        let ((ax, ay), (bx, by)) = (w[0], w[1]);
        let (dx, dy) = (bx - ax, by - ay);
        let l2 = dx * dx + dy * dy;
        let t = if l2 > 0.0 {
            (((x - ax) * dx + (y - ay) * dy) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let d = ((x - ax - t * dx).powi(2) + (y - ay - t * dy).powi(2)).sqrt();
        if d < best.2 {
            best = (k, t, d);
        }
    }
    best
}

/// Bilinear elevation at (x, y) between cell centres (clamped at the edges); NaN next to NODATA.
pub fn bilinear(dem: &Raster<f64>, x: f64, y: f64) -> f64 {
    let g = &dem.geom;
    let fx = ((x - g.x_min) / g.cell - 0.5).clamp(0.0, (g.ncols - 1) as f64);
    let fy = ((y - g.y_min) / g.cell - 0.5).clamp(0.0, (g.nrows - 1) as f64);
    let (i0, j0) = (fx.floor() as usize, fy.floor() as usize);
    let (i1, j1) = ((i0 + 1).min(g.ncols - 1), (j0 + 1).min(g.nrows - 1));
    let (tx, ty) = (fx - i0 as f64, fy - j0 as f64);
    (1.0 - ty) * ((1.0 - tx) * dem.get(i0, j0) + tx * dem.get(i1, j0))
        + ty * ((1.0 - tx) * dem.get(i0, j1) + tx * dem.get(i1, j1))
}

/// Burns a dam into the DEM: a wall along `line` whose crest is `crest`, with flanks falling at
/// `slope_deg` (the wall's inclination from the horizontal, in (0, 90)) on both sides down to
/// the ground. A cell centre at distance d from the line is raised to crest − d·tan(slope)
/// where that is above the ground (the section is a triangle on the line, cut by the ground:
/// a trapezoid above it), and every cell the line crosses is raised to the crest, so that the
/// rasterised crest is continuous (8-connected) and not lowered by the grid. The solver needs
/// no change: a raised bed is as well-balanced as any other. Returns the volume added (m³).
pub fn burn_dam(dem: &mut Raster<f64>, line: &Polyline, crest: Crest, slope_deg: f64) -> f64 {
    let g = dem.geom.clone();
    let ground = dem.clone();
    let tan = slope_deg.to_radians().tan();
    let crest_at = |k: usize, t: f64| -> f64 {
        match crest {
            Crest::Elevation(z) => z[k] + t * (z[(k + 1).min(z.len() - 1)] - z[k]),
            Crest::Height(h) => {
                let ((ax, ay), (bx, by)) = (line.points[k], line.points[k + 1]);
                bilinear(&ground, ax + t * (bx - ax), ay + t * (by - ay)) + h
            }
        }
    };
    // The flanks reach the ground within (highest crest − lowest ground)/tan of the line.
    let top = match crest {
        Crest::Elevation(z) => z.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        Crest::Height(h) => ground.max_finite().unwrap_or(0.0) + h,
    };
    let reach = ((top - ground.min_finite().unwrap_or(top)) / tan).max(0.0) + g.cell;
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in &line.points {
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    let col = |x: f64| (((x - g.x_min) / g.cell).floor().max(0.0) as usize).min(g.ncols);
    let row = |y: f64| (((y - g.y_min) / g.cell).floor().max(0.0) as usize).min(g.nrows);
    let (i0, i1) = (col(x0 - reach), (col(x1 + reach) + 1).min(g.ncols));
    let (j0, j1) = (row(y0 - reach), (row(y1 + reach) + 1).min(g.nrows));
    for j in j0..j1 {
        for i in i0..i1 {
            let z = ground.get(i, j);
            if !z.is_finite() {
                continue;
            }
            let (x, y) = g.center(i, j);
            let (k, t, d) = nearest_on_line(line, x, y);
            let wall = crest_at(k, t) - d * tan;
            if wall > z {
                dem.set(i, j, wall);
            }
        }
    }
    // The cells the line crosses, sampled at a quarter cell, take the crest.
    for (k, w) in line.points.windows(2).enumerate() {
        let ((ax, ay), (bx, by)) = (w[0], w[1]);
        let len = ((bx - ax).powi(2) + (by - ay).powi(2)).sqrt();
        let n = ((4.0 * len / g.cell).ceil() as usize).max(1);
        for s in 0..=n {
            let t = s as f64 / n as f64;
            let Some((i, j)) = g.cell_of(ax + t * (bx - ax), ay + t * (by - ay)) else {
                continue;
            };
            let zc = crest_at(k, t);
            if dem.get(i, j).is_finite() && zc > dem.get(i, j) {
                dem.set(i, j, zc);
            }
        }
    }
    let mut added = 0.0;
    for j in j0..j1 {
        for i in i0..i1 {
            let (a, b) = (dem.get(i, j), ground.get(i, j));
            if a.is_finite() && b.is_finite() {
                added += a - b;
            }
        }
    }
    added * g.cell_area()
}

/// Hillshade in [0, 1] (sun azimuth 315°, altitude 45°), NaN-safe (NODATA shades as 1).
///
/// The usual sin(alt) cos(slope) + cos(alt) sin(slope) cos(az − π/2 − aspect), with slope =
/// atan |∇z| and aspect = atan2(z_y, −z_x), in closed form: cos(slope) = 1/√(1 + |∇z|²), and
/// sin(slope) cos(… − aspect) = (−z_x cos(az − π/2) + z_y sin(az − π/2))/√(1 + |∇z|²). One
/// square root per cell instead of five trigonometric functions: this was most of the cost of
/// a map's background.
pub fn hillshade(dem: &Raster<f64>) -> Vec<f64> {
    let g = &dem.geom;
    let (az, alt) = (315f64.to_radians(), 45f64.to_radians());
    let th = az - std::f64::consts::FRAC_PI_2;
    let (sin_alt, cx, cy) = (alt.sin(), -alt.cos() * th.cos(), alt.cos() * th.sin());
    let mut out = vec![1.0; g.len()];
    for j in 0..g.nrows {
        for i in 0..g.ncols {
            let (zx, zy) = gradient(dem, i, j);
            if !(zx.is_finite() && zy.is_finite()) {
                continue;
            }
            let v = (sin_alt + cx * zx + cy * zy) / (1.0 + zx * zx + zy * zy).sqrt();
            out[g.idx(i, j)] = v.clamp(0.0, 1.0);
        }
    }
    out
}

/// Central-difference gradient (∂z/∂x, ∂z/∂y) at a cell, one-sided at edges and next to NODATA.
pub fn gradient(dem: &Raster<f64>, i: usize, j: usize) -> (f64, f64) {
    let g = &dem.geom;
    let z = |i: usize, j: usize| dem.get(i, j);
    let off = f64::NAN;
    let c = z(i, j);
    let xm = if i > 0 { z(i - 1, j) } else { off };
    let xp = if i + 1 < g.ncols { z(i + 1, j) } else { off };
    let ym = if j > 0 { z(i, j - 1) } else { off };
    let yp = if j + 1 < g.nrows { z(i, j + 1) } else { off };
    (
        central_difference(xm, c, xp, g.cell),
        central_difference(ym, c, yp, g.cell),
    )
}

/// The difference quotient of `gradient` along one axis at a cell of elevation `c` between
/// its neighbours `a` (behind) and `b` (ahead), each NaN where it is off the grid or NODATA:
/// central where both are there, one-sided where one is, 0 where neither. Written as selects,
/// so that a loop over a row of cells vectorises.
#[inline(always)]
pub fn central_difference(a: f64, c: f64, b: f64, cell: f64) -> f64 {
    let (ina, inb) = (a.is_finite(), b.is_finite());
    let num = if ina && inb {
        b - a
    } else if inb {
        b - c
    } else {
        c - a
    };
    let den = if ina && inb { 2.0 * cell } else { cell };
    if ina || inb { num / den } else { 0.0 }
}

/// One segment a → b of a polyline, with what a projection on it needs: its vector, squared
/// length, length, the length of the line before it (m) and its bounding box.
#[derive(Clone, Copy, Debug)]
struct Segment {
    a: (f64, f64),
    d: (f64, f64),
    l2: f64,
    l: f64,
    s0: f64,
    x: (f64, f64),
    y: (f64, f64),
}

impl Segment {
    fn new((ax, ay): (f64, f64), (bx, by): (f64, f64), s0: f64) -> Self {
        let d = (bx - ax, by - ay);
        let l2 = d.0 * d.0 + d.1 * d.1;
        Self {
            a: (ax, ay),
            d,
            l2,
            l: l2.sqrt(),
            s0,
            x: (ax.min(bx), ax.max(bx)),
            y: (ay.min(by), ay.max(by)),
        }
    }

    /// The distance from y to the box's rows: a lower bound of any point's distance at y.
    #[inline(always)]
    fn gap_y(&self, y: f64) -> f64 {
        (self.y.0 - y).max(y - self.y.1).max(0.0)
    }

    /// Replaces `best` (s, d) by the projection of (x, y) on the segment where it is nearer;
    /// skips a segment whose box is farther than `best` or `max_d` (the relative margin covers
    /// the rounding of both).
    #[inline(always)]
    fn offer(&self, x: f64, y: f64, max_d: f64, best: &mut (f64, f64)) {
        let ((ax, ay), (dx, dy)) = (self.a, self.d);
        let ex = (self.x.0 - x).max(x - self.x.1).max(0.0);
        let ey = self.gap_y(y);
        let bound = best.1.min(max_d) * (1.0 + 1e-9);
        if ex * ex + ey * ey > bound * bound {
            return;
        }
        let t = if self.l2 > 0.0 {
            (((x - ax) * dx + (y - ay) * dy) / self.l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (px, py) = (ax + t * dx, ay + t * dy);
        let d = ((x - px).powi(2) + (y - py).powi(2)).sqrt();
        if d < best.1 {
            *best = (self.s0 + t * self.l, d);
        }
    }
}

/// A polyline's segments measured once ([`Polyline::segments`]), to project the cells of a
/// grid row by row: the segments a row cannot come within `max_d` of are set aside for the
/// whole row, the others are tried in their order along the line, so each projection is
/// [`Polyline::project_within`]'s, bit for bit.
#[derive(Clone, Debug)]
pub struct Segments {
    segs: Vec<Segment>,
}

impl Segments {
    /// Into `near`: the indices, in order, of the segments that a point at ordinate y may be
    /// within `max_d` of. Any other is skipped by `project_within` whatever the point's x and
    /// the nearest found so far (its box's gap in y alone exceeds the bound). Returns the
    /// range of x their boxes span (empty where `near` is).
    pub fn near_row(&self, y: f64, max_d: f64, near: &mut Vec<usize>) -> (f64, f64) {
        let b = max_d * (1.0 + 1e-9);
        near.clear();
        let mut span = (f64::INFINITY, f64::NEG_INFINITY);
        for (k, s) in self.segs.iter().enumerate() {
            let ey = s.gap_y(y);
            if ey * ey <= b * b {
                near.push(k);
                span = (span.0.min(s.x.0), span.1.max(s.x.1));
            }
        }
        span
    }

    /// [`Polyline::project_within`] of (x, y), trying only the segments `near` (`near_row` of
    /// the point's y and the same `max_d`).
    pub fn project_within(&self, near: &[usize], x: f64, y: f64, max_d: f64) -> Option<(f64, f64)> {
        let mut best = (0.0, f64::INFINITY);
        for &k in near {
            self.segs[k].offer(x, y, max_d, &mut best);
        }
        (best.1 <= max_d).then_some(best)
    }
}

/// The point where segments p–q and u–v cross (strictly inside both), if they do.
fn segment_crossing(
    p: (f64, f64),
    q: (f64, f64),
    u: (f64, f64),
    v: (f64, f64),
) -> Option<(f64, f64)> {
    let (rx, ry) = (q.0 - p.0, q.1 - p.1);
    let (sx, sy) = (v.0 - u.0, v.1 - u.1);
    let den = rx * sy - ry * sx;
    if den == 0.0 {
        return None; // parallel (touching collinear edges are not counted)
    }
    let (wx, wy) = (u.0 - p.0, u.1 - p.1);
    let t = (wx * sy - wy * sx) / den;
    let s = (wx * ry - wy * rx) / den;
    let inside = |x: f64| x > 1e-12 && x < 1.0 - 1e-12;
    (inside(t) && inside(s)).then_some((p.0 + t * rx, p.1 + t * ry))
}

/// Overlaps of the cells of a target axis with those of a source axis: per target cell, the
/// source cells it overlaps and the overlap length (m).
fn axis_overlaps(
    t0: f64,
    tc: f64,
    tn: usize,
    s0: f64,
    sc: f64,
    sn: usize,
) -> Vec<Vec<(usize, f64)>> {
    (0..tn)
        .map(|k| {
            let (a, b) = (t0 + k as f64 * tc, t0 + (k + 1) as f64 * tc);
            let first = ((a - s0) / sc).floor().max(0.0) as usize;
            let last = (((b - s0) / sc).ceil().max(0.0) as usize).min(sn);
            (first..last)
                .filter_map(|m| {
                    let (sa, sb) = (s0 + m as f64 * sc, s0 + (m + 1) as f64 * sc);
                    let len = b.min(sb) - a.max(sa);
                    (len > 0.0).then_some((m, len))
                })
                .collect()
        })
        .collect()
}

/// A field given per unit area (a thickness, m) on `src`, remapped onto the cells of `target`
/// conservatively: each target cell takes the overlap-area-weighted mean of the source cells
/// it covers, NaN counting as 0, so Σ value × cell area is the same on both grids over their
/// overlap (to round-off) whether `target` is finer, coarser or offset, and no new extrema
/// appear (a field ≥ 0 stays ≥ 0). Target cells outside `src` get 0; the same grid is copied.
pub fn regrid_conservative(src: &Raster<f64>, target: &GridGeom) -> Vec<f64> {
    let g = &src.geom;
    let fin = |v: f64| if v.is_finite() { v } else { 0.0 };
    if g.same_grid(target) {
        return src.data.iter().map(|v| fin(*v)).collect();
    }
    let ox = axis_overlaps(
        target.x_min,
        target.cell,
        target.ncols,
        g.x_min,
        g.cell,
        g.ncols,
    );
    let oy = axis_overlaps(
        target.y_min,
        target.cell,
        target.nrows,
        g.y_min,
        g.cell,
        g.nrows,
    );
    let area = target.cell_area();
    let mut out = vec![0.0; target.len()];
    for (j, wy) in oy.iter().enumerate() {
        if wy.is_empty() {
            continue;
        }
        for (i, wx) in ox.iter().enumerate() {
            let mut s = 0.0;
            for &(sj, ly) in wy {
                for &(si, lx) in wx {
                    s += fin(src.get(si, sj)) * lx * ly;
                }
            }
            out[target.idx(i, j)] = s / area;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The closed-form hillshade is the trigonometric definition to a few roundings, on
    /// slopes from flat to steep in every direction, next to a NODATA cell too.
    #[test]
    fn hillshade_is_the_trigonometric_definition() {
        let (nx, ny) = (23, 19);
        let mut dem = Raster::filled(GridGeom::new(nx, ny, 0.0, 0.0, 5.0), 0.0);
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (i as f64, j as f64);
                dem.set(i, j, 3.0 * x * x - 2.0 * y * y + 40.0 * (0.7 * x).sin() * y);
            }
        }
        dem.set(4, 7, f64::NAN);
        let shade = hillshade(&dem);
        let (az, alt) = (315f64.to_radians(), 45f64.to_radians());
        let mut lit = 0;
        for j in 0..ny {
            for i in 0..nx {
                let c = dem.geom.idx(i, j);
                let (zx, zy) = gradient(&dem, i, j);
                if !(zx.is_finite() && zy.is_finite()) {
                    assert_eq!(shade[c], 1.0);
                    continue;
                }
                let slope = (zx * zx + zy * zy).sqrt().atan();
                let aspect = zy.atan2(-zx);
                let v = alt.sin() * slope.cos()
                    + alt.cos() * slope.sin() * (az - std::f64::consts::FRAC_PI_2 - aspect).cos();
                assert!(
                    (shade[c] - v.clamp(0.0, 1.0)).abs() <= 1e-14,
                    "cell {c}: {} vs {v} ({zx}, {zy})",
                    shade[c]
                );
                lit += usize::from(v > 0.0 && v < 1.0);
            }
        }
        assert!(lit > nx * ny / 2, "{lit} cells between 0 and 1");
    }

    #[test]
    fn a_bow_tie_crosses_itself_and_a_square_does_not() {
        let poly = |pts: &[(f64, f64)]| Polygon {
            rings: vec![pts.to_vec()],
        };
        let square = poly(&[(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)]);
        assert_eq!(square.self_intersection(), None);
        // A lopsided bow tie: its edges cross at (1, 0.5).
        let tie = poly(&[(0.0, 0.0), (3.0, 1.0), (3.0, 0.0), (0.0, 1.0)]);
        let (x, y) = tie.self_intersection().expect("crossing");
        assert!((x - 1.5).abs() < 1e-9 && (y - 0.5).abs() < 1e-9, "{x} {y}");
    }

    #[test]
    fn inclined_plane_has_its_slope() {
        let r = Synthetic::InclinedPlane {
            slope_deg: 30.0,
            length_m: 200.0,
            runout_m: 50.0,
            width_m: 40.0,
            cell_m: 2.0,
            transition_radius_m: 0.0,
        }
        .build()
        .unwrap();
        let (zx, zy) = gradient(&r, 10, 5);
        assert!((zx + 30f64.to_radians().tan()).abs() < 1e-12);
        assert!(zy.abs() < 1e-12);
        assert_eq!(r.get(r.geom.ncols - 1, 0), 0.0);
    }

    #[test]
    fn polygon_contains_and_area() {
        let p = Polygon {
            rings: vec![vec![(0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)]],
        };
        assert!(p.contains(1.0, 1.0));
        assert!(!p.contains(5.0, 1.0));
        assert!((p.area() - 12.0).abs() < 1e-12);
    }

    #[test]
    fn polyline_projection() {
        let l = Polyline {
            points: vec![(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)],
        };
        let (s, d) = l.project(10.5, 5.0);
        assert!((s - 15.0).abs() < 1e-12 && (d - 0.5).abs() < 1e-12);
        assert!((l.length() - 20.0).abs() < 1e-12);
    }

    /// The reference: every segment projected on, as before the pruning.
    fn brute_project(l: &Polyline, x: f64, y: f64) -> (f64, f64) {
        let mut best = (0.0, f64::INFINITY);
        let mut s0 = 0.0;
        for w in l.points.windows(2) {
            let (ax, ay) = w[0];
            let (bx, by) = w[1];
            let (dx, dy) = (bx - ax, by - ay);
            let l2 = dx * dx + dy * dy;
            let l = l2.sqrt();
            let t = if l2 > 0.0 {
                (((x - ax) * dx + (y - ay) * dy) / l2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (px, py) = (ax + t * dx, ay + t * dy);
            let d = ((x - px).powi(2) + (y - py).powi(2)).sqrt();
            if d < best.1 {
                best = (s0 + t * l, d);
            }
            s0 += l;
        }
        best
    }

    /// The pruned projection is the full one, bit for bit, wherever it answers, and answers
    /// exactly where the point is within the distance: a zigzag line with a repeated vertex,
    /// axis-parallel and diagonal segments, points on and around it.
    #[test]
    fn projection_within_a_distance_is_the_projection() {
        let l = Polyline {
            points: vec![
                (0.0, 0.0),
                (40.0, 0.0),
                (40.0, 0.0),
                (55.0, 30.0),
                (20.0, 45.0),
                (20.0, 80.0),
                (90.0, 81.5),
            ],
        };
        let mut seen = (0, 0);
        let (segs, mut near, mut rows_pruned) = (l.segments(), Vec::new(), 0);
        for a in 0..120 {
            for b in 0..110 {
                let (x, y) = (-10.0 + a as f64 * 0.9, -12.0 + b as f64 * 0.95);
                let full = brute_project(&l, x, y);
                assert_eq!(l.project(x, y), full, "({x}, {y})");
                for max_d in [0.0, 3.0, 12.5] {
                    segs.near_row(y, max_d, &mut near);
                    assert_eq!(
                        segs.project_within(&near, x, y, max_d),
                        l.project_within(x, y, max_d),
                        "({x}, {y}) within {max_d}: by rows"
                    );
                    rows_pruned += usize::from(near.len() < 6);
                    match l.project_within(x, y, max_d) {
                        Some(p) => {
                            assert_eq!(p, full, "({x}, {y}) within {max_d}");
                            seen.0 += 1;
                        }
                        None => {
                            assert!(full.1 > max_d, "({x}, {y}): {full:?} within {max_d}");
                            seen.1 += 1;
                        }
                    }
                }
            }
        }
        assert!(seen.0 > 1000 && seen.1 > 1000, "{seen:?}");
        assert!(
            rows_pruned > 1000,
            "rows that set segments aside: {rows_pruned}"
        );
    }
}

/// Resamples a DEM to square cells of `cell` metres over the same extent (rounded to whole
/// cells): block averages of the original cell centres when coarsening by 2× or more (so the
/// coarse DEM keeps the mean relief, not one sample of it), bilinear interpolation otherwise.
/// A new cell is NODATA when its block holds any NODATA, or when a bilinear neighbour is NODATA.
pub fn resample(dem: &Raster<f64>, cell: f64) -> Raster<f64> {
    let g = &dem.geom;
    let ncols = ((g.ncols as f64 * g.cell) / cell).floor().max(1.0) as usize;
    let nrows = ((g.nrows as f64 * g.cell) / cell).floor().max(1.0) as usize;
    let mut ng = GridGeom::new(ncols, nrows, g.x_min, g.y_min, cell);
    ng.crs_wkt = g.crs_wkt.clone();
    let mut out = Raster::filled(ng.clone(), f64::NAN);
    let coarsen = cell >= 2.0 * g.cell;
    for j in 0..nrows {
        for i in 0..ncols {
            let (x, y) = ng.center(i, j);
            let v = if coarsen {
                let (x0, x1) = (x - cell / 2.0, x + cell / 2.0);
                let (y0, y1) = (y - cell / 2.0, y + cell / 2.0);
                let ia = (((x0 - g.x_min) / g.cell - 0.5).ceil().max(0.0)) as usize;
                let ib = ((((x1 - g.x_min) / g.cell - 0.5).ceil()).max(0.0) as usize).min(g.ncols);
                let ja = (((y0 - g.y_min) / g.cell - 0.5).ceil().max(0.0)) as usize;
                let jb = ((((y1 - g.y_min) / g.cell - 0.5).ceil()).max(0.0) as usize).min(g.nrows);
                let (mut s, mut n) = (0.0, 0usize);
                let mut any_nan = false;
                for jj in ja..jb {
                    for ii in ia..ib {
                        let z = dem.get(ii, jj);
                        if z.is_finite() {
                            s += z;
                            n += 1;
                        } else {
                            any_nan = true;
                        }
                    }
                }
                if any_nan || n == 0 {
                    f64::NAN
                } else {
                    s / n as f64
                }
            } else {
                let fx = ((x - g.x_min) / g.cell - 0.5).clamp(0.0, (g.ncols - 1) as f64);
                let fy = ((y - g.y_min) / g.cell - 0.5).clamp(0.0, (g.nrows - 1) as f64);
                let (i0, j0) = (fx.floor() as usize, fy.floor() as usize);
                let (i1, j1) = ((i0 + 1).min(g.ncols - 1), (j0 + 1).min(g.nrows - 1));
                let (tx, ty) = (fx - i0 as f64, fy - j0 as f64);
                let z00 = dem.get(i0, j0);
                let z10 = dem.get(i1, j0);
                let z01 = dem.get(i0, j1);
                let z11 = dem.get(i1, j1);
                (1.0 - ty) * ((1.0 - tx) * z00 + tx * z10) + ty * ((1.0 - tx) * z01 + tx * z11)
            };
            out.set(i, j, v);
        }
    }
    out
}

#[cfg(test)]
mod resample_tests {
    use super::*;

    #[test]
    fn resampling_a_plane_keeps_the_plane() {
        let mut dem = Raster::filled(GridGeom::new(40, 30, 100.0, 200.0, 5.0), 0.0);
        for j in 0..30 {
            for i in 0..40 {
                let (x, y) = dem.geom.center(i, j);
                dem.set(i, j, 3.0 * x - 2.0 * y);
            }
        }
        for cell in [20.0, 10.0, 2.5] {
            let r = resample(&dem, cell);
            assert!((r.geom.cell - cell).abs() < 1e-12);
            for j in 1..r.geom.nrows - 1 {
                for i in 1..r.geom.ncols - 1 {
                    let (x, y) = r.geom.center(i, j);
                    assert!(
                        (r.get(i, j) - (3.0 * x - 2.0 * y)).abs() < 1e-9,
                        "cell {cell}: ({i},{j})"
                    );
                }
            }
        }
    }

    #[test]
    fn nodata_stays_nodata() {
        let mut dem = Raster::filled(GridGeom::new(8, 8, 0.0, 0.0, 5.0), 1.0);
        dem.set(0, 0, f64::NAN);
        let r = resample(&dem, 10.0);
        assert!(r.get(0, 0).is_nan());
        assert_eq!(r.get(3, 3), 1.0);
    }
}
