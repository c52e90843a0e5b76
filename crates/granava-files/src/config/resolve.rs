//! A scene file resolved into a [`Scene`]: the terrain and its grid, the physics sections
//! checked, the erodible cover and the thalweg.

use super::release::MAX_THICKNESS_M;
use super::scene_file::{Band, ErodibleCfg, SceneFile, read_scene_file};
use super::{ConfigError, check_crs, finite_points, obstacles};
use crate::io;
use crate::io::FileError;
use granava_core::scene::Scene;
use granava_core::terrain::{Polyline, Raster, Synthetic, rasterize};
use std::path::Path;

/// The fewest cells a terrain grid may have across either direction (`check_grid`).
pub(super) const MIN_GRID_CELLS: usize = 3;

/// Distance along the thalweg (m) of each cell centre within `half_width` of it, NaN elsewhere.
pub fn thalweg_coordinates(dem: &Raster<f64>, line: &Polyline, half_width: f64) -> Vec<f64> {
    let g = &dem.geom;
    let mut s = vec![f64::NAN; g.len()];
    let segs = line.segments();
    let mut near = Vec::new();
    for j in 0..g.nrows {
        // The segments a row's cells may be within the corridor of (a cell's y is its row's),
        // and the columns within the corridor of their boxes, with a cell to spare: a cell
        // farther than that from every box is farther than the corridor from the line.
        let (x0, x1) = segs.near_row(g.center(0, j).1, half_width, &mut near);
        if near.is_empty() {
            continue;
        }
        let col = |x: f64| (x - g.x_min) / g.cell;
        let i0 = (col(x0 - half_width).floor() - 1.0).max(0.0) as usize;
        let i1 = ((col(x1 + half_width).ceil() + 1.0).max(0.0) as usize).min(g.ncols);
        for i in i0..i1 {
            let (x, y) = g.center(i, j);
            let Some((sv, d)) = segs.project_within(&near, x, y, half_width) else {
                continue;
            };
            if d <= half_width && dem.get(i, j).is_finite() {
                s[g.idx(i, j)] = sv;
            }
        }
    }
    s
}

/// Loads and resolves a scene in one call.
pub fn load_scene(
    path: &Path,
    overrides: &[(String, toml::Value)],
) -> Result<(SceneFile, Scene), ConfigError> {
    let sf = read_scene_file(path, overrides)?;
    let sc = sf.resolve(path)?;
    Ok((sf, sc))
}

/// The parts of a thalweg file joined into one line, in file order: each next part continues
/// from the end of the line so far (within one cell), drawn either way; parts that do not meet
/// are refused with where the gap is.
pub(super) fn join_parts(parts: Vec<Polyline>, cell_m: f64) -> Result<Polyline, String> {
    let n = parts.len();
    let mut it = parts.into_iter().filter(|p| !p.points.is_empty());
    let mut line = it.next().unwrap_or_default();
    let d = |a: (f64, f64), b: (f64, f64)| ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
    for (k, mut part) in it.enumerate() {
        let (start, end) = (line.points[0], line.points[line.points.len() - 1]);
        let (first, last) = (part.points[0], part.points[part.points.len() - 1]);
        // The four ways the part can meet the line so far: (gap, turn the line, turn the part)
        // so that the part then continues from the line's end; the closest decides.
        let (gap, turn_line, turn_part) = [
            (d(end, first), false, false),
            (d(end, last), false, true),
            (d(start, last), true, true),
            (d(start, first), true, false),
        ]
        .into_iter()
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .unwrap_or((f64::INFINITY, false, false));
        if gap > cell_m {
            return Err(format!(
                "its {n} lines do not join end to end: line {} is {gap:.0} m from the ends of the lines before it (more than one {cell_m} m cell); merge them into one line",
                k + 2
            ));
        }
        if turn_line {
            line.points.reverse();
        }
        if turn_part {
            part.points.reverse();
        }
        // The shared vertex once.
        let skip = (gap == 0.0) as usize;
        line.points.extend(part.points.into_iter().skip(skip));
    }
    Ok(line)
}

/// Whether any point of the line, sampled every half cell, lies on a DEM cell with a value.
pub(super) fn crosses_the_dem(line: &Polyline, dem: &Raster<f64>) -> bool {
    let g = &dem.geom;
    let step = 0.5 * g.cell;
    line.points.windows(2).any(|w| {
        let ((ax, ay), (bx, by)) = (w[0], w[1]);
        let len = ((bx - ax).powi(2) + (by - ay).powi(2)).sqrt();
        let n = (len / step).ceil().max(1.0) as usize;
        (0..=n).any(|k| {
            let t = k as f64 / n as f64;
            g.cell_of(ax + t * (bx - ax), ay + t * (by - ay))
                .is_some_and(|(i, j)| dem.get(i, j).is_finite())
        })
    })
}

/// The DEM's elevation at the line's first (or last) point on a cell with a value, walking in
/// from that end; −∞ where none has one.
pub(super) fn end_elevation(line: &Polyline, dem: &Raster<f64>, last: bool) -> f64 {
    let g = &dem.geom;
    let mut pts: Vec<(f64, f64)> = line.points.clone();
    if last {
        pts.reverse();
    }
    pts.iter()
        .filter_map(|&(x, y)| g.cell_of(x, y).map(|(i, j)| dem.get(i, j)))
        .find(|z| z.is_finite())
        .unwrap_or(f64::NEG_INFINITY)
}

impl SceneFile {
    /// Checks the physics sections (friction, numerics, material, snow, erosion, deposition),
    /// the ones that build no array.
    pub(super) fn check_physics(&self, path: &Path) -> Result<(), ConfigError> {
        self.numerics
            .validate()
            .map_err(|m| FileError::invalid(path, m.to_string()))?;
        self.friction
            .validate()
            .map_err(|m| FileError::invalid(path, m.to_string()))?;
        self.snow
            .validate()
            .map_err(|m| FileError::invalid(path, m.to_string()))?;
        self.erosion
            .validate()
            .map_err(|m| FileError::invalid(path, m.to_string()))?;
        self.deposition
            .validate()
            .map_err(|m| FileError::invalid(path, m.to_string()))?;
        let rho = self.material.density_kg_m3;
        if !(rho > 0.0 && rho < 2000.0) {
            return Err(FileError::invalid(
                path,
                format!("material.density_kg_m3 must be in (0, 2000), got {rho}"),
            )
            .into());
        }
        Ok(())
    }

    /// Reads the files the scene names and builds the arrays the solver runs on.
    pub fn resolve(&self, path: &Path) -> Result<Scene, ConfigError> {
        self.resolve_with_warnings(path).map(|(s, _)| s)
    }

    /// [`SceneFile::resolve`], with the warnings about inputs that are accepted but probably
    /// not meant (a self-intersecting release polygon, a zero thickness), for the command to
    /// show.
    pub fn resolve_with_warnings(&self, path: &Path) -> Result<(Scene, Vec<String>), ConfigError> {
        self.check_physics(path)?;
        self.check_output(path)?;
        let (mut dem, default_thalweg) = self.terrain_raster(path)?;
        // Dams are part of the bed: everything after (release, erodible bands, metric) sees them.
        let dams = obstacles::dams(path, &mut dem, &self.dam)?;
        let resistance = obstacles::resistance(path, &dem, &self.resistance)?;
        let rel = self.released(path, &dem)?;
        let erodible_depth = self.erodible(path, &dem)?;
        let thalweg = self.thalweg(path, &dem, default_thalweg)?;
        let o = &self.output;
        let thalweg_s = thalweg
            .as_ref()
            .map(|l| thalweg_coordinates(&dem, l, o.corridor_half_width_m));
        let mut scene = Scene {
            dem,
            release_depth: rel.depth,
            release_outline: rel.outline,
            secondary: rel.secondary,
            inflow: rel.inflow,
            erodible_depth,
            friction: self.friction.clone(),
            numerics: self.numerics.clone(),
            density_kg_m3: self.material.density_kg_m3,
            thalweg,
            thalweg_s,
            front_depth_m: o.front_depth_m,
            snow: self.snow.clone(),
            erosion: self.erosion.clone(),
            deposition: self.deposition.clone(),
            resistance,
            dams,
        };
        scene.resolve_friction();
        let mut warnings = rel.warnings;
        warnings.extend(scene.run_length_warning());
        Ok((scene, warnings))
    }

    /// Checks the output section's thresholds and snapshot times.
    pub(super) fn check_output(&self, path: &Path) -> Result<(), ConfigError> {
        let o = &self.output;
        for (k, v) in [
            ("output.pressure_threshold_kpa", o.pressure_threshold_kpa),
            ("output.corridor_half_width_m", o.corridor_half_width_m),
            ("output.front_depth_m", o.front_depth_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(
                    FileError::invalid(path, format!("{k} must be positive, got {v}")).into(),
                );
            }
        }
        if let Some(t) = o.snapshots.iter().find(|t| !(t.is_finite() && **t >= 0.0)) {
            return Err(FileError::invalid(
                path,
                format!("output.snapshots: {t} is not a time ≥ 0 s"),
            )
            .into());
        }
        Ok(())
    }

    /// The profile line: from `output.thalweg` (a file), `output.thalweg_line`, or the
    /// terrain's own; at least two distinct points.
    pub(super) fn thalweg(
        &self,
        path: &Path,
        dem: &Raster<f64>,
        default_thalweg: Option<Polyline>,
    ) -> Result<Option<Polyline>, ConfigError> {
        let o = &self.output;
        let thalweg = match (&o.thalweg, &o.thalweg_line) {
            (Some(_), Some(_)) => {
                return Err(FileError::invalid(
                    path,
                    "output: give either `thalweg` (file) or `thalweg_line`, not both",
                )
                .into());
            }
            (Some(f), None) => {
                let (lines, crs) = io::read_lines(f)?;
                check_crs(path, dem, f, crs.as_deref())?;
                if lines.is_empty() {
                    return Err(FileError::invalid(
                        path,
                        format!("output.thalweg: {} holds no line", f.display()),
                    )
                    .into());
                }
                Some(join_parts(lines, dem.geom.cell).map_err(|why| {
                    FileError::invalid(path, format!("output.thalweg: {}: {why}", f.display()))
                })?)
            }
            (None, Some(pts)) => {
                finite_points(path, "output.thalweg_line", pts)?;
                Some(Polyline {
                    points: pts.iter().map(|p| (p[0], p[1])).collect(),
                })
            }
            (None, None) => default_thalweg,
        };
        let Some(mut l) = thalweg else {
            return Ok(None);
        };
        if l.points.len() < 2 || l.length() <= 0.0 {
            return Err(FileError::invalid(
                path,
                "output: the thalweg needs at least two distinct points",
            )
            .into());
        }
        let g = &dem.geom;
        if !crosses_the_dem(&l, dem) {
            return Err(FileError::invalid(
                path,
                format!(
                    "output: the thalweg lies wholly outside the DEM's cells with a value (x {:.1}..{:.1}, y {:.1}..{:.1}); check its coordinates and CRS",
                    g.x_min,
                    g.x_max(),
                    g.y_min,
                    g.y_max()
                ),
            )
            .into());
        }
        // Distances are measured from the line's start: it must start at the top, however it
        // was digitised.
        let (z0, z1) = (end_elevation(&l, dem, false), end_elevation(&l, dem, true));
        if z1 > z0 {
            l.points.reverse();
        }
        Ok(Some(l))
    }

    pub(super) fn terrain_raster(
        &self,
        path: &Path,
    ) -> Result<(Raster<f64>, Option<Polyline>), ConfigError> {
        match (&self.terrain.dem, &self.terrain.synthetic) {
            (Some(f), None) => {
                let dem = io::read_dem(f)?;
                let g = &dem.geom;
                match self.terrain.resample_m {
                    None => {
                        self.check_grid(
                            path,
                            g.ncols,
                            g.nrows,
                            "crop the DEM or set terrain.resample_m to a coarser cell size",
                        )?;
                        Ok((dem, None))
                    }
                    Some(c) if c.is_finite() && c > 0.0 && c <= 1000.0 => {
                        let (w, h) = (g.ncols as f64 * g.cell, g.nrows as f64 * g.cell);
                        let (nc, nr) = ((w / c).ceil(), (h / c).ceil());
                        // Beyond usize the grid is refused anyway: saturate.
                        self.check_grid(
                            path,
                            nc as usize,
                            nr as usize,
                            &format!("set terrain.resample_m to a coarser cell size than {c} m"),
                        )?;
                        Ok((granava_core::terrain::resample(&dem, c), None))
                    }
                    Some(c) => Err(FileError::invalid(
                        path,
                        format!("terrain.resample_m must be in (0, 1000] m, got {c}"),
                    )
                    .into()),
                }
            }
            (None, Some(_)) if self.terrain.resample_m.is_some() => Err(FileError::invalid(
                path,
                "terrain.resample_m applies to a DEM file; set terrain.synthetic.cell_m instead",
            )
            .into()),
            (None, Some(s)) => {
                if let Some((nc, nr)) = s.dims() {
                    self.check_grid(path, nc, nr, "set terrain.synthetic.cell_m to a larger cell size, or make the terrain smaller")?;
                }
                let r = s
                    .build()
                    .map_err(|e| FileError::invalid(path, format!("terrain.synthetic: {}", e.0)))?;
                // Synthetic paths run down the x axis at y = 0.
                let g = &r.geom;
                let line = match s {
                    Synthetic::Bowl { .. } => None,
                    _ => Some(Polyline {
                        points: vec![(g.x_min, 0.0), (g.x_max(), 0.0)],
                    }),
                };
                Ok((r, line))
            }
            _ => Err(FileError::invalid(
                path,
                "terrain: give exactly one of `dem` (a file) or `synthetic` (a table)",
            )
            .into()),
        }
    }

    /// Refuses a grid of `ncols × nrows` cells (with this scene's snapshots) above the memory
    /// budget; `fix` names the key to change.
    pub(super) fn check_grid(
        &self,
        path: &Path,
        ncols: usize,
        nrows: usize,
        fix: &str,
    ) -> Result<(), ConfigError> {
        // A cell on the grid's edge has no free-surface slope towards it (its one-sided
        // difference is zero, minmod zero): a grid with no inner row or column would have
        // nothing driven and report a flow at rest at once.
        if ncols < MIN_GRID_CELLS || nrows < MIN_GRID_CELLS {
            return Err(FileError::invalid(
                path,
                format!(
                    "the terrain grid is {ncols} × {nrows} cells; the solver needs at least {MIN_GRID_CELLS} × {MIN_GRID_CELLS} (a cell on the grid's edge is not driven towards it): use a larger DEM or smaller cells"
                ),
            )
            .into());
        }
        // Each snapshot keeps a depth and a speed field.
        let extra = 16u64.saturating_mul(self.output.snapshots.len() as u64);
        io::budget::check_grid(ncols, nrows, extra, fix)
            .map_err(|e| FileError::invalid(path, e.to_string()).into())
    }

    /// The erodible snow depth (m, slope-normal) of every cell: from `[erodible]`'s areas,
    /// elevation bands or one depth, 0 without the table or on NODATA.
    pub(super) fn erodible(&self, path: &Path, dem: &Raster<f64>) -> Result<Vec<f64>, ConfigError> {
        let n = dem.geom.len();
        let Some(e) = &self.erodible else {
            return Ok(vec![0.0; n]);
        };
        let (bands, base_depth) = erodible_bands(path, e)?;
        let by_band = |z: f64| bands.iter().find(|b| z >= b.above_m).map(|b| b.depth_m);
        let mut out = vec![0.0; n];
        let area_depth = match &e.areas {
            None => None,
            Some(f) => Some(erodible_areas(path, dem, f, e, base_depth)?),
        };
        if area_depth.is_none() && bands.is_empty() && base_depth.is_none() {
            return Err(FileError::invalid(
                path,
                "erodible: give `areas` with `depth_m`/`depth_attribute`, `bands`, or `depth_m`",
            )
            .into());
        }
        for c in 0..n {
            let z = dem.data[c];
            if !z.is_finite() {
                continue;
            }
            out[c] = match &area_depth {
                Some(ad) => match ad[c] {
                    Some(d) if bands.is_empty() => d,
                    Some(_) => by_band(z).unwrap_or(0.0),
                    None => 0.0,
                },
                None if !bands.is_empty() => by_band(z).unwrap_or(0.0),
                None => base_depth.unwrap_or(0.0),
            };
        }
        Ok(out)
    }
}

/// `[erodible]`'s bands, checked and from the highest down, and its one depth, checked.
fn erodible_bands(path: &Path, e: &ErodibleCfg) -> Result<(Vec<Band>, Option<f64>), ConfigError> {
    let mut bands = e.bands.clone();
    for b in &bands {
        if !(b.depth_m.is_finite() && b.depth_m >= 0.0 && b.above_m.is_finite()) {
            return Err(FileError::invalid(
                path,
                format!(
                    "erodible.bands: band above {} m has depth {} m; depths must be ≥ 0",
                    b.above_m, b.depth_m
                ),
            )
            .into());
        }
    }
    bands.sort_by(|a, b| b.above_m.total_cmp(&a.above_m));
    // Two bands from the same elevation would let their order in the file pick the depth.
    if let Some(w) = bands.windows(2).find(|w| w[0].above_m == w[1].above_m) {
        return Err(FileError::invalid(
            path,
            format!(
                "erodible.bands: two bands start at above_m = {} m (depths {} and {} m); each band needs its own lower elevation: merge them or move one",
                w[0].above_m, w[0].depth_m, w[1].depth_m
            ),
        )
        .into());
    }
    let base_depth = e.depth_m;
    if let Some(d) = base_depth
        && !(d.is_finite() && (0.0..=MAX_THICKNESS_M).contains(&d))
    {
        return Err(FileError::invalid(
            path,
            format!("erodible.depth_m must be in [0, {MAX_THICKNESS_M}] m, got {d}"),
        )
        .into());
    }
    if let Some(b) = bands.iter().find(|b| b.depth_m > MAX_THICKNESS_M) {
        return Err(FileError::invalid(
            path,
            format!(
                "erodible.bands: band above {} m has depth {} m; more than {MAX_THICKNESS_M} m is not physical",
                b.above_m, b.depth_m
            ),
        )
        .into());
    }
    Ok((bands, base_depth))
}

/// The depth each cell of `[erodible]`'s polygons `f` takes (None outside them): the table's
/// `depth_m` where given, else each polygon's `depth_attribute`, else 0.
fn erodible_areas(
    path: &Path,
    dem: &Raster<f64>,
    f: &Path,
    e: &ErodibleCfg,
    base_depth: Option<f64>,
) -> Result<Vec<Option<f64>>, ConfigError> {
    let n = dem.geom.len();
    let attr = if base_depth.is_some() {
        None
    } else {
        e.depth_attribute.as_deref()
    };
    let layer = io::read_polygons(f, attr)?;
    check_crs(path, dem, f, layer.crs_wkt.as_deref())?;
    let mut d = vec![None; n];
    for (k, p) in layer.polygons.iter().enumerate() {
        let v = base_depth.or(layer.values.get(k).copied().flatten());
        if let Some(d) = v
            && !(d.is_finite() && (0.0..=MAX_THICKNESS_M).contains(&d))
        {
            return Err(FileError::invalid(
                path,
                format!(
                    "erodible depth of polygon {k} of {} is {d} m; it must be in [0, {MAX_THICKNESS_M}] m (slope-normal)",
                    f.display()
                ),
            )
            .into());
        }
        let mask = rasterize(&dem.geom, std::slice::from_ref(p));
        for (c, m) in mask.iter().enumerate() {
            if *m {
                d[c] = Some(v.unwrap_or(0.0));
            }
        }
    }
    Ok(d)
}
