//! Site observations (`observations/<site>/site.toml`) and synthetic twins made from a run.
//!
//! A site file names the scene it belongs to and what was observed there: the affected area
//! (polygons), the deposit outline, the deposit volume (a value with σ, or a range), runout
//! points, front positions along the thalweg at given times and flow volumes at given times.
//! Every observation is optional, but a site must hold at least one. Relative paths are
//! resolved against the site file's directory. [`Site::load`] reads the scene's DEM (through
//! [`config::load_scene`]) and checks every polygon against it: not empty, inside the DEM
//! extent, no ring crossing itself, and the same CRS as the DEM where both are known.
//!
//! ```toml
//! name = "avaKot (synthetic twin)"
//! scene = "../../configs/avakot.toml"       # relative to this file
//! affected = "affected.geojson"            # optional: .geojson or .shp, one or more polygons
//! deposit = "deposit.geojson"              # optional
//! domain = "domain.geojson"                # optional evaluation domain (default: the cells
//!                                          # in the scene's thalweg corridor, else the DEM)
//! runout_points = [[x, y]]                 # optional, map coordinates (m)
//! notes = "free text"                      # optional
//! deposit_volume = { value_m3 = 1.2e5, sigma_m3 = 1e4 }   # or { min_m3 = 1e5, max_m3 = 3e5 }
//! front_positions = [{ t_s = 60.0, distance_m = 1200.0 }] # along the thalweg (m)
//! flow_volumes = [{ t_s = 200.0, volume_m3 = 2.2e5 }]    # volume of the avalanche at t
//! [affected_by]                            # what "affected" means (default as AvaFrame):
//! field = "peak_pressure_kpa"              # or "peak_depth_m", "peak_speed_m_s"
//! threshold = 1.0                          # affected where the peak field exceeds it
//! ```
//!
//! [`make_twin`] runs a scene and writes such a site from the result (`granava observe`), with
//! optional seeded outline jitter and volume error, and a `truth.toml` of the parameters used.

use std::path::{Component, Path, PathBuf};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::config::{self, ConfigError, SceneFile};
use crate::io::{self, FileError, IoError};
use crate::measure;
use crate::scene::Scene;
use crate::solver::{self, Observer, Outcome, RunOptions, SolverError};
use crate::terrain::{GridGeom, Polygon, rasterize};

/// File name of a site inside its folder.
pub const SITE_FILE: &str = "site.toml";
/// File name of a twin's truth inside its folder.
pub const TRUTH_FILE: &str = "truth.toml";
/// Final depth (m) above which a twin's cell counts as deposit.
pub const DEPOSIT_DEPTH_M: f64 = 0.1;

/// Error of a site file or of making a twin. Each message names the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum SiteError {
    /// The site file, or a file it names, is unreadable or wrong.
    #[error(transparent)]
    File(#[from] FileError),
    /// A polygon layer the site file names under `key` cannot be read.
    #[error("{path}: `{key}`: {source}")]
    Layer {
        path: PathBuf,
        key: &'static str,
        source: IoError,
    },
    #[error("{path}: `scene`: {source}")]
    Scene {
        path: PathBuf,
        source: Box<ConfigError>,
    },
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("simulating {path}: {source}")]
    Solver { path: PathBuf, source: SolverError },
    #[error("{0}")]
    Request(String),
}

impl From<IoError> for SiteError {
    fn from(e: IoError) -> Self {
        SiteError::File(e.into())
    }
}

/// A site file as written (paths as given).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteFile {
    /// Free text naming the site.
    pub name: String,
    /// The scene TOML the site belongs to, relative to the site file.
    pub scene: PathBuf,
    /// Affected-area polygons (shapefile or GeoJSON).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub affected: Option<PathBuf>,
    /// Deposit polygons (shapefile or GeoJSON).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deposit: Option<PathBuf>,
    /// Evaluation-domain polygons; default: the thalweg corridor of the scene, else the DEM.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub domain: Option<PathBuf>,
    /// Observed runout points [[x, y], ...] (map coordinates, m).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub runout_points: Vec<[f64; 2]>,
    /// Free text: sources, dates, caveats.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub notes: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deposit_volume: Option<VolumeCfg>,
    #[serde(default)]
    pub affected_by: AffectedBy,
    /// Front positions along the thalweg (m, horizontal) at times (s).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub front_positions: Vec<FrontPosition>,
    /// Volume of the avalanche (m³, flowing with what it entrained) at times (s).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub flow_volumes: Vec<FlowVolume>,
}

/// `deposit_volume`: either `{ value_m3, sigma_m3 }` (σ 0: no stated uncertainty) or
/// `{ min_m3, max_m3 }`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeCfg {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value_m3: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_m3: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_m3: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_m3: Option<f64>,
}

/// A checked deposit volume.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Volume {
    /// A measured value with its standard deviation (m³); σ = 0 when none was stated.
    Value { value_m3: f64, sigma_m3: f64 },
    /// A range (m³), min ≤ max.
    Range { min_m3: f64, max_m3: f64 },
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontPosition {
    pub t_s: f64,
    pub distance_m: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlowVolume {
    pub t_s: f64,
    pub volume_m3: f64,
}

/// Which peak field defines the affected area.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum AffectedField {
    #[default]
    #[serde(rename = "peak_pressure_kpa")]
    PeakPressureKpa,
    #[serde(rename = "peak_depth_m")]
    PeakDepthM,
    #[serde(rename = "peak_speed_m_s")]
    PeakSpeedMS,
}

/// `[affected_by]`: a cell is affected where the peak `field` exceeds `threshold`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AffectedBy {
    pub field: AffectedField,
    pub threshold: f64,
}

impl Default for AffectedBy {
    fn default() -> Self {
        Self {
            field: AffectedField::PeakPressureKpa,
            threshold: 1.0,
        }
    }
}

impl AffectedBy {
    /// The affected cells of a simulated outcome.
    pub fn mask(&self, out: &Outcome) -> Vec<bool> {
        let f = match self.field {
            AffectedField::PeakPressureKpa => &out.peak_pressure_kpa,
            AffectedField::PeakDepthM => &out.peak_depth,
            AffectedField::PeakSpeedMS => &out.peak_speed,
        };
        f.iter().map(|v| *v > self.threshold).collect()
    }
}

/// A checked site: polygons read, paths absolute, on the grid of its scene's DEM.
#[derive(Clone, Debug)]
pub struct Site {
    /// The site file.
    pub path: PathBuf,
    /// The file as written, with its paths made absolute.
    pub file: SiteFile,
    pub name: String,
    /// The scene file (absolute).
    pub scene_path: PathBuf,
    /// Grid of the scene's DEM.
    pub geom: GridGeom,
    pub affected: Option<Vec<Polygon>>,
    pub deposit: Option<Vec<Polygon>>,
    pub domain_polygons: Option<Vec<Polygon>>,
    /// Cells where model and observation are compared.
    pub domain: Vec<bool>,
    pub deposit_volume: Option<Volume>,
    pub runout_points: Vec<(f64, f64)>,
    pub front_positions: Vec<FrontPosition>,
    pub flow_volumes: Vec<FlowVolume>,
    pub affected_by: AffectedBy,
}

use crate::config::abs;

impl Site {
    /// Reads and checks a site file (see the module documentation for the format).
    pub fn load(path: &Path) -> Result<Site, SiteError> {
        Ok(Self::load_with_scene(path)?.0)
    }

    /// Like [`Site::load`], also returning the scene it resolved (default parameters).
    pub fn load_with_scene(path: &Path) -> Result<(Site, SceneFile, Scene), SiteError> {
        let text = io::read_text(path)?;
        let sf: SiteFile = io::parse_toml(path, &text)?;
        if sf.name.trim().is_empty() {
            return Err(FileError::invalid(path, "`name` is empty; give the site a name").into());
        }
        let base = path.parent().unwrap_or(Path::new("."));
        let mut file = sf.clone();
        file.scene = abs(base, &sf.scene);
        for p in [&mut file.affected, &mut file.deposit, &mut file.domain]
            .into_iter()
            .flatten()
        {
            *p = abs(base, p);
        }
        let (scene_file, scene) =
            config::load_scene(&file.scene, &[]).map_err(|e| SiteError::Scene {
                path: path.to_path_buf(),
                source: Box::new(e),
            })?;
        let geom = scene.dem.geom.clone();
        let polys = |key: &'static str, f: &Option<PathBuf>| -> Result<_, SiteError> {
            f.as_deref()
                .map(|f| read_checked(path, key, f, &geom))
                .transpose()
        };
        let affected = polys("affected", &file.affected)?;
        let deposit = polys("deposit", &file.deposit)?;
        let domain_polygons = polys("domain", &file.domain)?;

        let deposit_volume = match &file.deposit_volume {
            None => None,
            Some(v) => Some(check_volume(path, v)?),
        };
        let inside = |x: f64, y: f64| {
            x >= geom.x_min && x <= geom.x_max() && y >= geom.y_min && y <= geom.y_max()
        };
        for (k, p) in file.runout_points.iter().enumerate() {
            if !(p[0].is_finite() && p[1].is_finite() && inside(p[0], p[1])) {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "`runout_points`: point {k} ({}, {}) lies outside the DEM (x {:.1}..{:.1}, y {:.1}..{:.1}); check its coordinates and CRS",
                        p[0],
                        p[1],
                        geom.x_min,
                        geom.x_max(),
                        geom.y_min,
                        geom.y_max()
                    ),
                ).into());
            }
        }
        for (k, f) in file.front_positions.iter().enumerate() {
            if !(f.t_s.is_finite() && f.t_s >= 0.0 && f.distance_m.is_finite())
                || f.distance_m < 0.0
            {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "`front_positions`: entry {k} has t_s = {}, distance_m = {}; both must be ≥ 0 (s, m along the thalweg)",
                        f.t_s, f.distance_m
                    ),
                ).into());
            }
        }
        if !file.front_positions.is_empty() && scene.thalweg.is_none() {
            return Err(FileError::invalid(
                path,
                "`front_positions` are distances along the thalweg, but the scene has none; set output.thalweg in the scene",
            ).into());
        }
        for (k, f) in file.flow_volumes.iter().enumerate() {
            if !(f.t_s.is_finite() && f.t_s >= 0.0 && f.volume_m3.is_finite()) || f.volume_m3 < 0.0
            {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "`flow_volumes`: entry {k} has t_s = {}, volume_m3 = {}; both must be ≥ 0",
                        f.t_s, f.volume_m3
                    ),
                )
                .into());
            }
        }
        let thr = file.affected_by.threshold;
        if !(thr.is_finite() && thr > 0.0) {
            return Err(FileError::invalid(
                path,
                format!("`affected_by.threshold` must be positive, got {thr}"),
            )
            .into());
        }
        if affected.is_none()
            && deposit.is_none()
            && deposit_volume.is_none()
            && file.runout_points.is_empty()
            && file.front_positions.is_empty()
            && file.flow_volumes.is_empty()
        {
            return Err(FileError::invalid(
                path,
                "the site holds no observation; give at least one of `affected`, `deposit`, `deposit_volume`, `runout_points`, `front_positions`, `flow_volumes`",
            ).into());
        }

        let finite: Vec<bool> = scene.dem.data.iter().map(|z| z.is_finite()).collect();
        let domain: Vec<bool> = match (&domain_polygons, &scene.thalweg_s) {
            (Some(p), _) => rasterize(&geom, p)
                .into_iter()
                .zip(&finite)
                .map(|(a, b)| a && *b)
                .collect(),
            (None, Some(s)) => s.iter().map(|v| v.is_finite()).collect(),
            (None, None) => finite,
        };
        if !domain.iter().any(|d| *d) {
            return Err(FileError::invalid(
                path,
                "the evaluation domain holds no cell of the DEM; check `domain` (or the scene's thalweg and corridor)",
            ).into());
        }
        let site = Site {
            path: path.to_path_buf(),
            name: file.name.clone(),
            scene_path: file.scene.clone(),
            geom,
            affected,
            deposit,
            domain_polygons,
            domain,
            deposit_volume,
            runout_points: file.runout_points.iter().map(|p| (p[0], p[1])).collect(),
            front_positions: file.front_positions.clone(),
            flow_volumes: file.flow_volumes.clone(),
            affected_by: file.affected_by,
            file,
        };
        Ok((site, scene_file, scene))
    }

    /// Observed affected cells (centre inside a polygon), if an outline was given.
    pub fn affected_mask(&self) -> Option<Vec<bool>> {
        self.affected.as_ref().map(|p| rasterize(&self.geom, p))
    }

    /// Observed deposit cells, if a deposit outline was given.
    pub fn deposit_mask(&self) -> Option<Vec<bool>> {
        self.deposit.as_ref().map(|p| rasterize(&self.geom, p))
    }
}

fn check_volume(path: &Path, v: &VolumeCfg) -> Result<Volume, SiteError> {
    let bad = |msg: String| -> SiteError {
        FileError::invalid(path, format!("`deposit_volume`: {msg}")).into()
    };
    let nonneg = |k: &str, x: f64| {
        if x.is_finite() && x >= 0.0 {
            Ok(x)
        } else {
            Err(bad(format!("{k} must be a volume ≥ 0 m³, got {x}")))
        }
    };
    match (v.value_m3, v.sigma_m3, v.min_m3, v.max_m3) {
        (Some(val), sigma, None, None) => Ok(Volume::Value {
            value_m3: nonneg("value_m3", val)?,
            sigma_m3: nonneg("sigma_m3", sigma.unwrap_or(0.0))?,
        }),
        (None, None, Some(lo), Some(hi)) => {
            let (lo, hi) = (nonneg("min_m3", lo)?, nonneg("max_m3", hi)?);
            if lo > hi {
                return Err(bad(format!(
                    "min_m3 = {lo} is larger than max_m3 = {hi}; swap them"
                )));
            }
            Ok(Volume::Range {
                min_m3: lo,
                max_m3: hi,
            })
        }
        _ => Err(bad(
            "give either { value_m3, sigma_m3 } or { min_m3, max_m3 }".into(),
        )),
    }
}

/// Reads a polygon layer and checks it against the DEM grid.
fn read_checked(
    site: &Path,
    key: &'static str,
    file: &Path,
    geom: &GridGeom,
) -> Result<Vec<Polygon>, SiteError> {
    let layer = io::read_polygons(file, None).map_err(|e| SiteError::Layer {
        path: site.to_path_buf(),
        key,
        source: e,
    })?;
    let fd = file.display();
    if let (Some(a), Some(b)) = (geom.crs_wkt.as_deref(), layer.crs_wkt.as_deref())
        && !io::crs_equivalent(a, b)
    {
        let name = |w: &str| w.split('"').nth(1).unwrap_or("?").to_string();
        return Err(FileError::invalid(
            site,
            format!(
                "`{key}`: {fd} is in CRS \"{}\" but the scene's DEM is in \"{}\"; reproject it (e.g. in QGIS) to the DEM's CRS",
                name(b),
                name(a)
            ),
        ).into());
    }
    if layer.polygons.is_empty() {
        return Err(FileError::invalid(
            site,
            format!("`{key}`: {fd} holds no polygon; draw at least one"),
        )
        .into());
    }
    let tol = 1e-6 * geom.cell;
    for (k, p) in layer.polygons.iter().enumerate() {
        if p.rings.first().is_none_or(|r| r.len() < 3) || !(p.area() > 0.0) {
            return Err(FileError::invalid(
                site,
                format!("`{key}`: polygon {k} of {fd} is empty (no area); delete it or redraw it"),
            )
            .into());
        }
        for (r, ring) in p.rings.iter().enumerate() {
            if let Some(&(x, y)) = ring.iter().find(|(x, y)| {
                !(*x >= geom.x_min - tol
                    && *x <= geom.x_max() + tol
                    && *y >= geom.y_min - tol
                    && *y <= geom.y_max() + tol)
            }) {
                return Err(FileError::invalid(
                    site,
                    format!(
                        "`{key}`: polygon {k} of {fd} has a vertex at ({x:.1}, {y:.1}) outside the DEM (x {:.1}..{:.1}, y {:.1}..{:.1}); check its coordinates and CRS",
                        geom.x_min,
                        geom.x_max(),
                        geom.y_min,
                        geom.y_max()
                    ),
                ).into());
            }
            if let Some((a, b, (x, y))) = ring_crossing(ring) {
                return Err(FileError::invalid(
                    site,
                    format!(
                        "`{key}`: ring {r} of polygon {k} of {fd} intersects itself: edges {a} and {b} meet at ({x:.1}, {y:.1}); redraw the outline so its edges do not cross (a bow-tie is two polygons)"
                    ),
                ).into());
            }
        }
    }
    Ok(layer.polygons)
}

fn orient(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> f64 {
    (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)
}

/// Whether segments p–q and r–s cross in their interiors or overlap along a stretch.
/// Touching at a single point (a vertex) is allowed: it does not change which cell centres lie
/// inside, and outlines traced from a raster touch themselves where cells meet at a corner.
fn segments_cross(
    p: (f64, f64),
    q: (f64, f64),
    r: (f64, f64),
    s: (f64, f64),
) -> Option<(f64, f64)> {
    let (o1, o2) = (orient(p, q, r), orient(p, q, s));
    let (o3, o4) = (orient(r, s, p), orient(r, s, q));
    let opposite = |a: f64, b: f64| (a > 0.0 && b < 0.0) || (a < 0.0 && b > 0.0);
    if opposite(o1, o2) && opposite(o3, o4) {
        let t = o3 / (o3 - o4);
        return Some((p.0 + t * (q.0 - p.0), p.1 + t * (q.1 - p.1)));
    }
    if o1 == 0.0 && o2 == 0.0 {
        // Collinear: overlap of positive length along the line?
        let (dx, dy) = (q.0 - p.0, q.1 - p.1);
        let l2 = dx * dx + dy * dy;
        if l2 == 0.0 {
            return None;
        }
        let t = |a: (f64, f64)| ((a.0 - p.0) * dx + (a.1 - p.1) * dy) / l2;
        let (tr, ts) = (t(r), t(s));
        let (lo, hi) = (tr.min(ts).max(0.0), tr.max(ts).min(1.0));
        if hi > lo {
            let m = (lo + hi) / 2.0;
            return Some((p.0 + m * dx, p.1 + m * dy));
        }
    }
    None
}

/// First pair of edges (by index, edge k from vertex k to k + 1) of a ring that cross or
/// overlap, with where: an O(n²) check of every pair. Adjacent edges only fail by folding back.
pub fn ring_crossing(ring: &[(f64, f64)]) -> Option<(usize, usize, (f64, f64))> {
    let n = ring.len();
    if n < 3 {
        return None;
    }
    let seg = |k: usize| (ring[k], ring[(k + 1) % n]);
    for a in 0..n {
        let (p, q) = seg(a);
        for b in a + 1..n {
            let (r, s) = seg(b);
            let adjacent = b == a + 1 || (a == 0 && b == n - 1);
            if adjacent {
                // Sharing one vertex; they only overlap when collinear and folding back.
                let (shared, u, v) = if b == a + 1 { (q, p, s) } else { (p, q, r) };
                let (u1, v1) = (
                    (u.0 - shared.0, u.1 - shared.1),
                    (v.0 - shared.0, v.1 - shared.1),
                );
                if orient(shared, u, v) == 0.0 && u1.0 * v1.0 + u1.1 * v1.1 > 0.0 {
                    return Some((a, b, shared));
                }
                continue;
            }
            if let Some(x) = segments_cross(p, q, r, s) {
                return Some((a, b, x));
            }
        }
    }
    None
}

// ---------------------------------------------------------------------------------------------
// Outlines of a mask

/// Traces the cell-boundary outline of a mask into polygons (outer rings counter-clockwise,
/// holes clockwise, in map coordinates, vertices only at corners). Cells that meet only at a
/// corner belong to different rings (4-connectivity), so `rasterize(geom, &trace_mask(..))`
/// gives back the mask exactly.
pub fn trace_mask(geom: &GridGeom, mask: &[bool]) -> Vec<Polygon> {
    let (nc, nr) = (geom.ncols, geom.nrows);
    if mask.len() != geom.len() || geom.is_empty() {
        return Vec::new();
    }
    let inside = |i: isize, j: isize| {
        i >= 0
            && j >= 0
            && (i as usize) < nc
            && (j as usize) < nr
            && mask[j as usize * nc + i as usize]
    };
    let nv = nc + 1;
    let vid = |i: usize, j: usize| j * nv + i;
    // Outgoing boundary edges per vertex: bit d for direction d (0 E, 1 N, 2 W, 3 S), each
    // with the inside cell on its left.
    let mut out = vec![0u8; nv * (nr + 1)];
    let mut n_edges = 0usize;
    for j in 0..nr {
        for i in 0..nc {
            if !mask[j * nc + i] {
                continue;
            }
            let (ii, jj) = (i as isize, j as isize);
            for (nb, v, d) in [
                (inside(ii, jj - 1), vid(i, j), 0u8),
                (inside(ii + 1, jj), vid(i + 1, j), 1),
                (inside(ii, jj + 1), vid(i + 1, j + 1), 2),
                (inside(ii - 1, jj), vid(i, j + 1), 3),
            ] {
                if !nb {
                    out[v] |= 1 << d;
                    n_edges += 1;
                }
            }
        }
    }
    let step = |v: usize, d: u8| -> usize {
        match d {
            0 => v + 1,
            1 => v + nv,
            2 => v - 1,
            _ => v - nv,
        }
    };
    let xy = |v: usize| {
        (
            geom.x_min + (v % nv) as f64 * geom.cell,
            geom.y_min + (v / nv) as f64 * geom.cell,
        )
    };
    // The inside cell on the left of edge (v, d), as its centre.
    let left_cell = |v: usize, d: u8| {
        let (vi, vj) = ((v % nv) as f64, (v / nv) as f64);
        let (ci, cj) = match d {
            0 => (vi, vj),
            1 => (vi - 1.0, vj),
            2 => (vi - 1.0, vj - 1.0),
            _ => (vi, vj - 1.0),
        };
        (
            geom.x_min + (ci + 0.5) * geom.cell,
            geom.y_min + (cj + 0.5) * geom.cell,
        )
    };
    let mut used = vec![0u8; out.len()];
    // (ring, signed area, a point inside the mask next to the ring)
    type Traced = (Vec<(f64, f64)>, f64, (f64, f64));
    let mut rings: Vec<Traced> = Vec::new();
    for v0 in 0..out.len() {
        for d0 in 0..4u8 {
            if out[v0] & (1 << d0) == 0 || used[v0] & (1 << d0) != 0 {
                continue;
            }
            let mut pts = Vec::new();
            let (mut v, mut d) = (v0, d0);
            for _ in 0..=n_edges {
                used[v] |= 1 << d;
                let w = step(v, d);
                // Prefer the left turn at a corner shared by two diagonal cells.
                let Some(nd) = [(d + 1) % 4, d, (d + 3) % 4]
                    .into_iter()
                    .find(|c| out[w] & (1 << c) != 0)
                else {
                    break;
                };
                if nd != d {
                    pts.push(xy(w));
                }
                (v, d) = (w, nd);
                if (v, d) == (v0, d0) {
                    break;
                }
            }
            let n = pts.len();
            let a2: f64 = (0..n)
                .map(|k| {
                    let ((x0, y0), (x1, y1)) = (pts[k], pts[(k + 1) % n]);
                    x0 * y1 - x1 * y0
                })
                .sum();
            if n >= 4 {
                rings.push((pts, a2 / 2.0, left_cell(v0, d0)));
            }
        }
    }
    let mut polys: Vec<Polygon> = Vec::new();
    let mut areas = Vec::new();
    let mut holes = Vec::new();
    for (r, a, c) in rings {
        if a > 0.0 {
            polys.push(Polygon { rings: vec![r] });
            areas.push(a);
        } else {
            holes.push((r, c));
        }
    }
    for (h, (x, y)) in holes {
        let parent = (0..polys.len())
            .filter(|&k| {
                Polygon {
                    rings: vec![polys[k].rings[0].clone()],
                }
                .contains(x, y)
            })
            .min_by(|&a, &b| areas[a].total_cmp(&areas[b]));
        if let Some(k) = parent {
            polys[k].rings.push(h);
        }
    }
    polys
}

/// Moves every vertex by a random offset of up to `r_max` m (uniform over the disc), kept in
/// the DEM extent. A ring whose draw would cross itself is drawn again (up to 50 times, the
/// last ten with a shrinking radius); it stays as it was if none works.
fn jitter(polys: &mut [Polygon], r_max: f64, geom: &GridGeom, rng: &mut StdRng) {
    for p in polys {
        for ring in &mut p.rings {
            let orig = ring.clone();
            for attempt in 0..50 {
                let r = if attempt < 40 {
                    r_max
                } else {
                    r_max * 0.5f64.powi(attempt - 39)
                };
                let cand: Vec<(f64, f64)> = orig
                    .iter()
                    .map(|&(x, y)| {
                        let th = std::f64::consts::TAU * rng.random::<f64>();
                        let rr = r * rng.random::<f64>().sqrt();
                        (
                            (x + rr * th.cos()).clamp(geom.x_min, geom.x_max()),
                            (y + rr * th.sin()).clamp(geom.y_min, geom.y_max()),
                        )
                    })
                    .collect();
                let area = Polygon {
                    rings: vec![cand.clone()],
                }
                .area();
                if area > 0.0 && ring_crossing(&cand).is_none() {
                    *ring = cand;
                    break;
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Synthetic twins

/// What `granava observe` asks for.
#[derive(Clone, Debug)]
pub struct TwinRequest<'a> {
    pub scene: &'a Path,
    /// The site folder to write.
    pub out: &'a Path,
    pub overrides: &'a [(String, toml::Value)],
    pub seed: u64,
    /// Largest random move of an outline vertex (m); 0: the exact cell outline.
    pub outline_jitter_m: f64,
    /// Relative error R of the deposit volume: σ = R × volume, value perturbed by N(0, σ).
    pub volume_error: Option<f64>,
}

/// What a twin holds, for the caller to report.
#[derive(Clone, Debug)]
pub struct TwinReport {
    pub site_path: PathBuf,
    pub affected_cells: usize,
    pub affected_area_m2: f64,
    pub deposit_cells: usize,
    /// Volume left on the ground at the end of the run (m³): deposited plus still flowing.
    pub deposited_m3: f64,
    /// The volume written as observed (perturbed when a volume error is asked for).
    pub observed_volume_m3: f64,
    pub runout_m: Option<f64>,
    pub runout_point: Option<(f64, f64)>,
}

/// `to` relative to the directory `dir` (both made absolute; symlinks resolved where they
/// exist), with `/` separators so the file reads the same everywhere.
fn relative_to(dir: &Path, to: &Path) -> String {
    let full = |p: &Path| {
        p.canonicalize()
            .or_else(|_| std::path::absolute(p))
            .unwrap_or_else(|_| p.to_path_buf())
    };
    let (d, t) = (full(dir), full(to));
    let dc: Vec<Component> = d.components().collect();
    let tc: Vec<Component> = t.components().collect();
    let common = dc.iter().zip(&tc).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return t.to_string_lossy().into_owned();
    }
    let mut parts: Vec<String> = vec!["..".into(); dc.len() - common];
    parts.extend(
        tc[common..]
            .iter()
            .map(|c| c.as_os_str().to_string_lossy().into_owned()),
    );
    parts.join("/")
}

/// Flattens a TOML value into `prefix.key = value` lines.
fn flatten(prefix: &str, v: &toml::Value, out: &mut Vec<(String, String)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                flatten(&format!("{prefix}.{k}"), x, out);
            }
        }
        other => out.push((prefix.to_string(), other.to_string())),
    }
}

/// Runs the scene and writes a synthetic twin site into `req.out`: `affected.geojson`,
/// `deposit.geojson` (when anything deposits), `truth.toml` and, last, `site.toml`. The site
/// written is loaded back with [`Site::load`] before returning.
///
/// Affected: peak pressure above the scene's `output.pressure_threshold_kpa`; deposit: final
/// depth above [`DEPOSIT_DEPTH_M`]; deposit volume: all material on the ground at the end
/// (`Budget.deposited_m3 + Budget.flowing_m3`, matching the deposit outline); runout point: the
/// centre of the affected cell furthest along the thalweg.
pub fn make_twin(req: &TwinRequest, obs: &mut dyn Observer) -> Result<TwinReport, SiteError> {
    let x = req.outline_jitter_m;
    if !(x.is_finite() && x >= 0.0) {
        return Err(SiteError::Request(format!(
            "--outline-jitter-m must be a distance ≥ 0 m, got {x}"
        )));
    }
    if let Some(r) = req.volume_error
        && !(r.is_finite() && r >= 0.0)
    {
        return Err(SiteError::Request(format!(
            "--volume-error must be a relative error ≥ 0 (e.g. 0.1 for 10 %), got {r}"
        )));
    }
    let (sf, scene) = config::load_scene(req.scene, req.overrides)?;
    if !req.overrides.is_empty() {
        // The site file names the scene without overrides: its grid must be the same.
        let (_, plain) = config::load_scene(req.scene, &[])?;
        if !plain.dem.geom.same_grid(&scene.dem.geom) {
            return Err(SiteError::Request(format!(
                "the overrides change the grid of {}; a twin must lie on the scene's own DEM, so put terrain changes into a scene file of their own",
                req.scene.display()
            )));
        }
    }
    let outcome =
        solver::run(&scene, &RunOptions::default(), obs).map_err(|e| SiteError::Solver {
            path: req.scene.to_path_buf(),
            source: e,
        })?;
    let geom = &scene.dem.geom;
    let thr = sf.output.pressure_threshold_kpa;
    let affected_by = AffectedBy {
        field: AffectedField::PeakPressureKpa,
        threshold: thr,
    };
    let finite: Vec<bool> = scene.dem.data.iter().map(|z| z.is_finite()).collect();
    let mask: Vec<bool> = affected_by
        .mask(&outcome)
        .into_iter()
        .zip(&finite)
        .map(|(a, b)| a && *b)
        .collect();
    let affected_cells = mask.iter().filter(|m| **m).count();
    if affected_cells == 0 {
        return Err(SiteError::Request(format!(
            "{}: no cell's peak pressure exceeds output.pressure_threshold_kpa = {thr} kPa, so the run affected nothing and there is nothing to observe",
            req.scene.display()
        )));
    }
    let dep_mask: Vec<bool> = outcome
        .final_depth
        .iter()
        .zip(&finite)
        .map(|(h, f)| *h > DEPOSIT_DEPTH_M && *f)
        .collect();
    let deposit_cells = dep_mask.iter().filter(|m| **m).count();

    // Every random draw comes from the seed, one stream per purpose, so that asking for a
    // volume error does not change the outline and the other way round.
    let stream = |k: u64| StdRng::seed_from_u64(req.seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut affected = trace_mask(geom, &mask);
    let mut deposit = trace_mask(geom, &dep_mask);
    if x > 0.0 {
        jitter(&mut affected, x, geom, &mut stream(1));
        jitter(&mut deposit, x, geom, &mut stream(2));
    }
    // The deposit is all the material left on the ground at the end (what `final_depth` holds
    // and `deposit.geojson` outlines): what the deposition process laid down plus what was
    // still counted as flowing when the run stopped (`Budget.deposited_m3` alone is often a
    // small part of it).
    let deposited = outcome.budget.deposited_m3 + outcome.budget.flowing_m3;
    let (value, sigma) = match req.volume_error {
        Some(r) if r > 0.0 => {
            let s = r * deposited;
            let z: f64 = StandardNormal.sample(&mut stream(3));
            ((deposited + s * z).max(0.0), s)
        }
        _ => (deposited, 0.0),
    };
    let runout = measure::runout_m(&scene, &mask);
    let runout_point = match (&scene.thalweg_s, runout) {
        (Some(s), Some(r)) => s
            .iter()
            .zip(&mask)
            .position(|(sv, m)| *m && *sv == r)
            .map(|c| geom.center(c % geom.ncols, c / geom.ncols)),
        _ => None,
    };

    let out = req.out;
    std::fs::create_dir_all(out).map_err(|e| IoError::Io {
        path: out.to_path_buf(),
        action: "create the site folder",
        source: e,
    })?;
    let site_path = out.join(SITE_FILE);
    for stale in [site_path.clone(), out.join("deposit.geojson")] {
        if stale.exists() {
            std::fs::remove_file(&stale).map_err(|e| IoError::Io {
                path: stale.clone(),
                action: "remove the old file",
                source: e,
            })?;
        }
    }
    let crs = geom.crs_wkt.as_deref();
    io::write_polygons_geojson(&out.join("affected.geojson"), &affected, crs)?;
    if !deposit.is_empty() {
        io::write_polygons_geojson(&out.join("deposit.geojson"), &deposit, crs)?;
    }

    let scene_rel = relative_to(out, req.scene);
    let scene_name = sf.name.clone().unwrap_or_else(|| {
        req.scene
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scene".into())
    });
    let friction = toml::Value::try_from(&sf.friction)
        .map_err(|e| SiteError::Request(format!("cannot write the friction parameters: {e}")))?;
    let mut params = Vec::new();
    flatten("friction", &friction, &mut params);
    let set_text: Vec<String> = req
        .overrides
        .iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect();

    let mut head = String::new();
    head.push_str(&format!(
        "# Synthetic twin of the scene {scene_rel}, made by {}:\n",
        crate::VERSION_LINE
    ));
    head.push_str(&format!(
        "#   granava observe SCENE --out SITE --seed {}{}{}{}\n",
        req.seed,
        if x > 0.0 {
            format!(" --outline-jitter-m {x}")
        } else {
            String::new()
        },
        req.volume_error
            .map_or(String::new(), |r| format!(" --volume-error {r}")),
        set_text
            .iter()
            .map(|s| format!(" --set {s}"))
            .collect::<String>()
    ));
    head.push_str(
        "# Parameters that produced it (the scene's resolved values, overrides applied):\n",
    );
    for (k, v) in &params {
        head.push_str(&format!("#   {k} = {v}\n"));
    }
    if set_text.is_empty() {
        head.push_str("# Overrides: none (the scene's own parameters).\n");
    } else {
        head.push_str("# Overrides:\n");
        for s in &set_text {
            head.push_str(&format!("#   {s}\n"));
        }
    }
    head.push_str(&format!(
        "# Truth (for checking a calibration): {TRUTH_FILE}. Affected: peak pressure > {thr} kPa \
         ({affected_cells} cells); deposit: final depth > {DEPOSIT_DEPTH_M} m ({deposit_cells} cells); \
         simulated deposit volume (deposited + flowing at the end) {deposited:.6e} m³.\n\n"
    ));

    let site = SiteFile {
        name: format!("{scene_name} (synthetic twin)"),
        scene: PathBuf::from(&scene_rel),
        affected: Some(PathBuf::from("affected.geojson")),
        deposit: (!deposit.is_empty()).then(|| PathBuf::from("deposit.geojson")),
        domain: None,
        runout_points: runout_point.iter().map(|&(x, y)| [x, y]).collect(),
        notes: Some(format!(
            "synthetic twin: granava observe, seed {}, outline jitter {x} m, volume error {}",
            req.seed,
            req.volume_error.map_or("none".into(), |r| format!("{r}"))
        )),
        deposit_volume: Some(VolumeCfg {
            value_m3: Some(value),
            sigma_m3: Some(sigma),
            min_m3: None,
            max_m3: None,
        }),
        affected_by,
        front_positions: Vec::new(),
        flow_volumes: Vec::new(),
    };
    let body = toml::to_string(&site)
        .map_err(|e| SiteError::Request(format!("cannot write {}: {e}", site_path.display())))?;

    // truth.toml: what produced the twin.
    let mut truth = toml::Table::new();
    truth.insert("scene".into(), scene_rel.clone().into());
    truth.insert(
        "seed".into(),
        match i64::try_from(req.seed) {
            Ok(s) => toml::Value::Integer(s),
            Err(_) => toml::Value::String(req.seed.to_string()),
        },
    );
    truth.insert("outline_jitter_m".into(), x.into());
    if let Some(r) = req.volume_error {
        truth.insert("volume_error".into(), r.into());
    }
    let mut ov = toml::Table::new();
    for (k, v) in req.overrides {
        ov.insert(k.clone(), v.clone());
    }
    truth.insert("overrides".into(), toml::Value::Table(ov));
    truth.insert("friction".into(), friction);
    let mut oc = toml::Table::new();
    oc.insert("deposit_volume_m3".into(), deposited.into());
    oc.insert("deposited_m3".into(), outcome.budget.deposited_m3.into());
    oc.insert("flowing_at_end_m3".into(), outcome.budget.flowing_m3.into());
    oc.insert(
        "stop_reason".into(),
        format!("{:?}", outcome.stop_reason).into(),
    );
    oc.insert("observed_volume_m3".into(), value.into());
    oc.insert("affected_cells".into(), (affected_cells as i64).into());
    oc.insert(
        "affected_area_m2".into(),
        (affected_cells as f64 * geom.cell_area()).into(),
    );
    oc.insert("deposit_cells".into(), (deposit_cells as i64).into());
    if let Some(r) = runout {
        oc.insert("runout_m".into(), r.into());
    }
    truth.insert("outcome".into(), toml::Value::Table(oc));
    let truth_text = format!(
        "# The truth behind the synthetic twin in this folder: the overrides applied to the scene \
         and the resolved friction parameters of the run, for tests of calibration.\n{}",
        toml::to_string(&truth)
            .map_err(|e| SiteError::Request(format!("cannot write {TRUTH_FILE}: {e}")))?
    );
    io::write_bytes_atomic(&out.join(TRUTH_FILE), truth_text.as_bytes())?;
    io::write_bytes_atomic(&site_path, format!("{head}{body}").as_bytes())?;

    Site::load(&site_path)?;
    Ok(TwinReport {
        site_path,
        affected_cells,
        affected_area_m2: affected_cells as f64 * geom.cell_area(),
        deposit_cells,
        deposited_m3: deposited,
        observed_volume_m3: value,
        runout_m: runout,
        runout_point,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Masks from a small linear congruential generator: blobs, holes, diagonal contacts.
    fn masks() -> Vec<(GridGeom, Vec<bool>)> {
        let mut out = Vec::new();
        let mut s: u64 = 12345;
        for k in 0..60 {
            let (nc, nr) = (3 + k % 9, 2 + (k * 7) % 11);
            let g = GridGeom::new(nc, nr, 1000.0 + k as f64, -50.0, 2.5);
            let m = (0..nc * nr)
                .map(|_| {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (s >> 33) % 100 < 45 + (k as u64 % 3) * 10
                })
                .collect();
            out.push((g, m));
        }
        // A ring with a hole, closed only diagonally at one corner, and an island in a hole.
        let g = GridGeom::new(5, 5, 0.0, 0.0, 1.0);
        #[rustfmt::skip]
        let m = [
            1, 1, 1, 1, 0,
            1, 0, 0, 1, 0,
            1, 0, 1, 0, 1,
            1, 0, 0, 1, 0,
            1, 1, 1, 1, 0,
        ];
        out.push((g, m.iter().map(|v| *v == 1).collect()));
        let g = GridGeom::new(2, 2, 0.0, 0.0, 1.0);
        out.push((g, vec![true, false, false, true]));
        out
    }

    #[test]
    fn traced_outline_rasterises_back_to_the_mask() {
        for (g, m) in masks() {
            let polys = trace_mask(&g, &m);
            assert_eq!(rasterize(&g, &polys), m, "{g:?}");
            for p in &polys {
                for r in &p.rings {
                    assert!(ring_crossing(r).is_none(), "{r:?}");
                }
            }
        }
    }

    #[test]
    fn square_with_hole() {
        let g = GridGeom::new(3, 3, 0.0, 0.0, 1.0);
        let mut m = vec![true; 9];
        m[4] = false;
        let p = trace_mask(&g, &m);
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].rings.len(), 2);
        assert_eq!(p[0].rings[0].len(), 4);
        assert!((p[0].area() - 8.0).abs() < 1e-12);
    }

    #[test]
    fn bow_tie_crosses_and_square_does_not() {
        let bow = [(0.0, 0.0), (10.0, 10.0), (10.0, 0.0), (0.0, 10.0)];
        let (a, b, (x, y)) = ring_crossing(&bow).unwrap();
        assert_eq!((a, b), (0, 2));
        assert!((x - 5.0).abs() < 1e-12 && (y - 5.0).abs() < 1e-12);
        assert!(ring_crossing(&[(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]).is_none());
        // A spike folding back along itself.
        assert!(ring_crossing(&[(0.0, 0.0), (2.0, 0.0), (1.0, 0.0), (1.0, 1.0)]).is_some());
    }

    #[test]
    fn relative_paths() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("observations/x");
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(d.path().join("configs")).unwrap();
        let s = d.path().join("configs/s.toml");
        std::fs::write(&s, "").unwrap();
        assert_eq!(relative_to(&a, &s), "../../configs/s.toml");
    }
}
