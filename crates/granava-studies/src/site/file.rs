//! The site file (`observations/<site>/site.toml`): its serde types, [`Site::load`] in named
//! steps, and the checks of every observation against the scene's DEM.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::SiteError;
use granava_core::scene::Scene;
use granava_core::solver::Outcome;
use granava_core::terrain::{GridGeom, Polygon, rasterize, trace_mask};
use granava_files::config::{self, SceneFile, abs};
use granava_files::io::{self, FileError};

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
    /// Or the affected area as a raster (ESRI ASCII or GeoTIFF, any grid in the DEM's CRS):
    /// affected where its value exceeds `affected_threshold` (e.g. another model's peak
    /// pressure in kPa, or a mapped event rasterised as 1/0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub affected_raster: Option<PathBuf>,
    /// Threshold of `affected_raster`, in the raster's unit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub affected_threshold: Option<f64>,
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
    /// Observed deposit volume.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deposit_volume: Option<VolumeCfg>,
    /// What "affected" means for the `affected` outline.
    #[serde(default)]
    pub affected_by: AffectedBy,
    /// Front positions along the thalweg (m, horizontal) at times (s).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub front_positions: Vec<FrontPosition>,
    /// Volume of the avalanche (m³, flowing with what it entrained) at times (s).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub flow_volumes: Vec<FlowVolume>,
    /// Point observations (`[[point]]`): the peak speed or the arrival time at a coordinate
    /// (a radar or video record, a witness), each with its sd.
    #[serde(default, rename = "point", skip_serializing_if = "Vec::is_empty")]
    pub points: Vec<PointObs>,
}

/// `[[point]]`: what was observed at one coordinate. The simulated value is the cell's that
/// holds it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointObs {
    /// Label of the point: the likelihood's terms are `speed_<name>` and `arrival_<name>`.
    pub name: String,
    /// Map coordinates (m).
    pub x: f64,
    pub y: f64,
    /// Peak speed there (m/s) and its sd.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_speed_m_s: Option<ValueSd>,
    /// Time since release at which the flow arrived there (s) and its sd.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arrival_time_s: Option<ValueSd>,
}

/// An observed value and its sd, in the quantity's unit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValueSd {
    pub value: f64,
    pub sigma: f64,
}

/// `deposit_volume`: either `{ value_m3, sigma_m3 }` (σ 0: no stated uncertainty) or
/// `{ min_m3, max_m3 }`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeCfg {
    /// Measured volume (m³).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value_m3: Option<f64>,
    /// Its standard deviation (m³).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_m3: Option<f64>,
    /// Lower end of a range (m³).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_m3: Option<f64>,
    /// Upper end of a range (m³).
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

/// The avalanche front observed `distance_m` along the thalweg at `t_s`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontPosition {
    /// Time since release (s).
    pub t_s: f64,
    /// Horizontal distance along the thalweg (m).
    pub distance_m: f64,
}

/// The avalanche's volume `volume_m3` observed at `t_s`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlowVolume {
    /// Time since release (s).
    pub t_s: f64,
    /// Flowing volume with what it entrained (m³).
    pub volume_m3: f64,
}

/// Which peak field defines the affected area.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum AffectedField {
    /// Peak pressure (kPa).
    #[default]
    #[serde(rename = "peak_pressure_kpa")]
    PeakPressureKpa,
    /// Peak flow depth (m).
    #[serde(rename = "peak_depth_m")]
    PeakDepthM,
    /// Peak speed (m/s).
    #[serde(rename = "peak_speed_m_s")]
    PeakSpeedMS,
}

/// `[affected_by]`: a cell is affected where the peak `field` exceeds `threshold`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AffectedBy {
    /// The peak field compared.
    pub field: AffectedField,
    /// Affected where the field exceeds it (in the field's unit).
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
    /// Free text naming the site.
    pub name: String,
    /// The scene file (absolute).
    pub scene_path: PathBuf,
    /// Grid of the scene's DEM.
    pub geom: GridGeom,
    /// Affected-area polygons, if given.
    pub affected: Option<Vec<Polygon>>,
    /// Deposit polygons, if given.
    pub deposit: Option<Vec<Polygon>>,
    /// Evaluation-domain polygons, if given.
    pub domain_polygons: Option<Vec<Polygon>>,
    /// Cells where model and observation are compared.
    pub domain: Vec<bool>,
    /// Checked deposit volume, if given.
    pub deposit_volume: Option<Volume>,
    /// Observed runout points (map coordinates, m).
    pub runout_points: Vec<(f64, f64)>,
    /// Front positions along the thalweg.
    pub front_positions: Vec<FrontPosition>,
    /// Flow volumes at times.
    pub flow_volumes: Vec<FlowVolume>,
    /// Point observations, checked: inside the DEM, names unique, σ > 0.
    pub points: Vec<PointObs>,
    /// What "affected" means.
    pub affected_by: AffectedBy,
}

impl Site {
    /// Reads and checks a site file (see the module documentation for the format).
    pub fn load(path: &Path) -> Result<Site, SiteError> {
        Ok(Self::load_with_scene(path)?.0)
    }

    /// Like [`Site::load`], also returning the scene it resolved (default parameters).
    ///
    /// The checks run in the order the file is read, so the first error reported is the same
    /// whichever later entries are also wrong.
    pub fn load_with_scene(path: &Path) -> Result<(Site, SceneFile, Scene), SiteError> {
        let file = read_site_file(path)?;
        let (scene_file, scene) =
            config::load_scene(&file.scene, &[]).map_err(|e| SiteError::Scene {
                path: path.to_path_buf(),
                source: Box::new(e),
            })?;
        let geom = scene.dem.geom.clone();
        let layer = |key: &'static str, f: &Option<PathBuf>| -> Result<_, SiteError> {
            f.as_deref()
                .map(|f| read_checked(path, key, f, &geom))
                .transpose()
        };
        let affected = match affected_from_raster(path, &file, &geom)? {
            Some(p) => Some(p),
            None => layer("affected", &file.affected)?,
        };
        let deposit = layer("deposit", &file.deposit)?;
        let domain_polygons = layer("domain", &file.domain)?;
        let deposit_volume = file
            .deposit_volume
            .as_ref()
            .map(|v| check_volume(path, v))
            .transpose()?;
        check_runout_points(path, &file.runout_points, &geom)?;
        check_front_positions(path, &file.front_positions, scene.thalweg.is_some())?;
        check_flow_volumes(path, &file.flow_volumes)?;
        check_points(path, &file.points, &geom)?;
        check_threshold(path, file.affected_by.threshold)?;
        check_holds_observation(path, &file)?;
        let domain = evaluation_domain(path, &scene, domain_polygons.as_deref())?;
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
            points: file.points.clone(),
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

/// Reads and parses the site file, checks its name and makes the paths it names absolute
/// (relative to the file's directory): the one reader of a site file, for `Site::load` and
/// for `granava hazard` (the scene a posterior's site names).
pub fn read_site_file(path: &Path) -> Result<SiteFile, FileError> {
    let text = io::read_text(path)?;
    let mut file: SiteFile = io::parse_toml(path, &text)?;
    if file.name.trim().is_empty() {
        return Err(FileError::invalid(
            path,
            "`name` is empty; give the site a name",
        ));
    }
    let base = path.parent().unwrap_or(Path::new("."));
    file.scene = abs(base, &file.scene);
    for p in [
        &mut file.affected,
        &mut file.affected_raster,
        &mut file.deposit,
        &mut file.domain,
    ]
    .into_iter()
    .flatten()
    {
        *p = abs(base, p);
    }
    Ok(file)
}

/// Each `[[point]]` has a unique name of letters, digits, `_` or `-`, lies on a DEM cell, and
/// holds at least one observation, each a finite value ≥ 0 with a σ > 0.
fn check_points(path: &Path, points: &[PointObs], geom: &GridGeom) -> Result<(), SiteError> {
    let bad = |k: usize, msg: String| -> SiteError {
        FileError::invalid(path, format!("`point` {k}: {msg}")).into()
    };
    for (k, p) in points.iter().enumerate() {
        if p.name.is_empty()
            || !p
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(bad(
                k,
                format!(
                    "`name` = {:?}: give a label of letters, digits, `_` or `-` (it names the likelihood's terms)",
                    p.name
                ),
            ));
        }
        if points[..k].iter().any(|q| q.name == p.name) {
            return Err(bad(
                k,
                format!(
                    "`name` = {:?} is used twice; give each point its own",
                    p.name
                ),
            ));
        }
        if !(p.x.is_finite() && p.y.is_finite()) || geom.cell_of(p.x, p.y).is_none() {
            return Err(bad(
                k,
                format!(
                    "({}, {}) lies outside the DEM (x {:.1}..{:.1}, y {:.1}..{:.1}); check its coordinates and CRS",
                    p.x,
                    p.y,
                    geom.x_min,
                    geom.x_max(),
                    geom.y_min,
                    geom.y_max()
                ),
            ));
        }
        if p.peak_speed_m_s.is_none() && p.arrival_time_s.is_none() {
            return Err(bad(
                k,
                format!(
                    "{:?} observes nothing; give `peak_speed_m_s` or `arrival_time_s` = {{ value, sigma }}",
                    p.name
                ),
            ));
        }
        for (key, v) in [
            ("peak_speed_m_s", p.peak_speed_m_s),
            ("arrival_time_s", p.arrival_time_s),
        ] {
            if let Some(v) = v
                && !(v.value.is_finite() && v.value >= 0.0 && v.sigma.is_finite() && v.sigma > 0.0)
            {
                return Err(bad(
                    k,
                    format!(
                        "`{key}` = {{ value = {}, sigma = {} }}: the value must be ≥ 0 and the sigma > 0 (its measurement sd, in the same unit)",
                        v.value, v.sigma
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Every runout point is finite and inside the DEM extent.
fn check_runout_points(path: &Path, points: &[[f64; 2]], geom: &GridGeom) -> Result<(), SiteError> {
    let inside = |x: f64, y: f64| {
        x >= geom.x_min && x <= geom.x_max() && y >= geom.y_min && y <= geom.y_max()
    };
    for (k, p) in points.iter().enumerate() {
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
    Ok(())
}

/// Front positions have times and distances ≥ 0, and a thalweg to be measured along.
fn check_front_positions(
    path: &Path,
    fronts: &[FrontPosition],
    has_thalweg: bool,
) -> Result<(), SiteError> {
    for (k, f) in fronts.iter().enumerate() {
        if !(f.t_s.is_finite() && f.t_s >= 0.0 && f.distance_m.is_finite()) || f.distance_m < 0.0 {
            return Err(FileError::invalid(
                path,
                format!(
                    "`front_positions`: entry {k} has t_s = {}, distance_m = {}; both must be ≥ 0 (s, m along the thalweg)",
                    f.t_s, f.distance_m
                ),
            ).into());
        }
    }
    if !fronts.is_empty() && !has_thalweg {
        return Err(FileError::invalid(
            path,
            "`front_positions` are distances along the thalweg, but the scene has none; set output.thalweg in the scene",
        ).into());
    }
    Ok(())
}

/// Flow volumes have times and volumes ≥ 0.
fn check_flow_volumes(path: &Path, volumes: &[FlowVolume]) -> Result<(), SiteError> {
    for (k, f) in volumes.iter().enumerate() {
        if !(f.t_s.is_finite() && f.t_s >= 0.0 && f.volume_m3.is_finite()) || f.volume_m3 < 0.0 {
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
    Ok(())
}

/// The affected outline from `affected_raster`: the DEM cells whose centre lies in a raster
/// cell above `affected_threshold` (nearest cell: a footprint is categorical, so it is not
/// interpolated), traced into cell-edge polygons, so the rest of the site sees an outline as
/// if it had been drawn. None without `affected_raster`.
fn affected_from_raster(
    path: &Path,
    file: &SiteFile,
    geom: &GridGeom,
) -> Result<Option<Vec<Polygon>>, SiteError> {
    let bad = |msg: String| -> SiteError { FileError::invalid(path, msg).into() };
    let (raster_path, thr) = match (&file.affected_raster, file.affected_threshold) {
        (None, None) => return Ok(None),
        (None, Some(_)) => {
            return Err(bad(
                "`affected_threshold` is given without `affected_raster`; add the raster or remove the threshold".into(),
            ));
        }
        (Some(_), None) => {
            return Err(bad(
                "`affected_raster` needs `affected_threshold`: affected where the raster exceeds it (in the raster's unit, e.g. 1.0 for a peak pressure in kPa)".into(),
            ));
        }
        (Some(r), Some(t)) => (r, t),
    };
    if file.affected.is_some() {
        return Err(bad(
            "give the affected area as `affected` (polygons) or `affected_raster`, not both".into(),
        ));
    }
    if !thr.is_finite() {
        return Err(bad(format!(
            "`affected_threshold` must be a finite number, got {thr}"
        )));
    }
    let mask = raster_mask(path, raster_path, thr, geom)?;
    Ok(Some(trace_mask(geom, &mask)))
}

/// The DEM cells whose centre lies in a cell of the raster at `raster_path` above `thr`
/// (nearest cell), the raster's CRS checked against the DEM's; errors name `site` and the key
/// `affected_raster`. An empty mask is an error.
pub(super) fn raster_mask(
    path: &Path,
    raster_path: &Path,
    thr: f64,
    geom: &GridGeom,
) -> Result<Vec<bool>, SiteError> {
    let bad = |msg: String| -> SiteError { FileError::invalid(path, msg).into() };
    let r = io::read_raster(raster_path).map_err(|e| SiteError::Layer {
        path: path.to_path_buf(),
        key: "affected_raster",
        source: e,
    })?;
    let rd = raster_path.display();
    if let (Some(a), Some(b)) = (geom.crs_wkt.as_deref(), r.geom.crs_wkt.as_deref())
        && !io::crs_equivalent(a, b)
    {
        let name = |w: &str| w.split('"').nth(1).unwrap_or("?").to_string();
        return Err(bad(format!(
            "`affected_raster`: {rd} is in CRS \"{}\" but the scene's DEM is in \"{}\"; reproject it (e.g. in QGIS) to the DEM's CRS",
            name(b),
            name(a)
        )));
    }
    let mask: Vec<bool> = (0..geom.len())
        .map(|c| {
            let (x, y) = geom.center(c % geom.ncols, c / geom.ncols);
            r.geom
                .cell_of(x, y)
                .map(|(i, j)| r.data[j * r.geom.ncols + i])
                .is_some_and(|v| v.is_finite() && v > thr)
        })
        .collect();
    if !mask.iter().any(|m| *m) {
        return Err(bad(format!(
            "`affected_raster`: no cell of {rd} inside the DEM exceeds `affected_threshold` = {thr}; check the threshold, the raster's unit and that it covers the scene's DEM"
        )));
    }
    Ok(mask)
}

/// The `affected_by` threshold is finite and positive.
fn check_threshold(path: &Path, thr: f64) -> Result<(), SiteError> {
    if !(thr.is_finite() && thr > 0.0) {
        return Err(FileError::invalid(
            path,
            format!("`affected_by.threshold` must be positive, got {thr}"),
        )
        .into());
    }
    Ok(())
}

/// The site names at least one observation (a layer named here has been read already).
fn check_holds_observation(path: &Path, file: &SiteFile) -> Result<(), SiteError> {
    if file.affected.is_none()
        && file.affected_raster.is_none()
        && file.deposit.is_none()
        && file.deposit_volume.is_none()
        && file.runout_points.is_empty()
        && file.front_positions.is_empty()
        && file.flow_volumes.is_empty()
        && file.points.is_empty()
    {
        return Err(FileError::invalid(
            path,
            "the site holds no observation; give at least one of `affected`, `affected_raster`, `deposit`, `deposit_volume`, `runout_points`, `front_positions`, `flow_volumes`, `[[point]]`",
        ).into());
    }
    Ok(())
}

/// The cells where model and observation are compared: inside the `domain` polygons, else in
/// the scene's thalweg corridor, else the whole DEM; always where the DEM has a value.
fn evaluation_domain(
    path: &Path,
    scene: &Scene,
    polygons: Option<&[Polygon]>,
) -> Result<Vec<bool>, SiteError> {
    let finite: Vec<bool> = scene.dem.data.iter().map(|z| z.is_finite()).collect();
    let domain: Vec<bool> = match (polygons, &scene.thalweg_s) {
        (Some(p), _) => rasterize(&scene.dem.geom, p)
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
    Ok(domain)
}

/// Checks `deposit_volume`: a value with σ, or a range, every number ≥ 0.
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
        (Some(0.0), _, None, None) => Err(bad(
            "value_m3 is 0 m³: the volume term compares ln volumes, so a deposit of nothing cannot be one; drop `deposit_volume` if nothing was measured, or give the measured volume".into(),
        )),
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
            if hi == 0.0 {
                return Err(bad(
                    "max_m3 is 0 m³: a deposit of nothing cannot be compared on the volume term's log scale; drop `deposit_volume` or give the measured range".into(),
                ));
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

/// Twice the signed area of triangle a–b–c: positive when c lies left of a→b.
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
