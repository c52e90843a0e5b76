//! Scene files (TOML): serde types with unknown keys rejected, parameter overrides by dotted
//! name, validation, and resolution into a `Scene` (reading the files a scene names).
//!
//! Relative paths in a scene are resolved against the scene file's directory, and the resolved
//! scene (written next to every result) holds them absolute, so it can be re-run from anywhere.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::io::{self, FileError, IoError, RasterFormat};
use granava_core::physics::Friction;
use granava_core::physics::processes::{Deposition, Erosion, Snow};
use granava_core::scene::{Inflow, Numerics, Scene, SecondaryRelease};
use granava_core::terrain::{Polygon, Polyline, Raster, Synthetic, rasterize};

mod obstacles;
pub use obstacles::{DamCfg, MAX_DAM_HEIGHT_M, ResistanceCfg};

/// A configuration error; the message names the file and the key, and says how to fix it.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The scene file, or a file it names, is unreadable or wrong.
    #[error(transparent)]
    File(#[from] FileError),
}

impl From<IoError> for ConfigError {
    fn from(e: IoError) -> Self {
        ConfigError::File(e.into())
    }
}

/// A scene file.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    /// Free text naming the scene.
    #[serde(default)]
    pub name: Option<String>,
    pub terrain: TerrainCfg,
    pub release: ReleaseCfg,
    #[serde(default)]
    pub erodible: Option<ErodibleCfg>,
    pub friction: Friction,
    #[serde(default)]
    pub numerics: Numerics,
    #[serde(default)]
    pub material: MaterialCfg,
    /// Snow temperature and flocculation (granular law).
    #[serde(default)]
    pub snow: Snow,
    /// Erosion at the head, where `[erodible]` snow lies.
    #[serde(default)]
    pub erosion: Erosion,
    /// Deposition of slow plugs (default: on with the granular law).
    #[serde(default)]
    pub deposition: Deposition,
    #[serde(default)]
    pub output: OutputCfg,
    /// Resistance areas (forest): `[[resistance]]` tables.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub resistance: Vec<ResistanceCfg>,
    /// Dams: `[[dam]]` tables, burnt into the DEM.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dam: Vec<DamCfg>,
    /// Secondary release areas, released when the flow reaches them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub secondary_release: Option<SecondaryCfg>,
}

/// Exactly one of `dem` (ESRI ASCII `.asc` or GeoTIFF) or `synthetic`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainCfg {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dem: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub synthetic: Option<Synthetic>,
    /// Resample the DEM to this cell size (m) before running: block means when coarsening,
    /// bilinear when refining. Default: the DEM's own cells.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resample_m: Option<f64>,
}

/// One path, or a list of them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PathList {
    One(PathBuf),
    Many(Vec<PathBuf>),
}

impl PathList {
    pub fn paths(&self) -> &[PathBuf] {
        match self {
            PathList::One(p) => std::slice::from_ref(p),
            PathList::Many(v) => v,
        }
    }
    fn paths_mut(&mut self) -> &mut [PathBuf] {
        match self {
            PathList::One(p) => std::slice::from_mut(p),
            PathList::Many(v) => v,
        }
    }
}

/// Release: polygons with a slope-normal thickness (or a thickness raster), and/or an inflow
/// hydrograph.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReleaseCfg {
    /// Release polygons: shapefile or GeoJSON; a list of files makes one release scenario per
    /// file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub areas: Option<PathList>,
    /// Slope-normal release thickness (m) per cell, ESRI ASCII or GeoTIFF on any grid
    /// (remapped onto the DEM's conservatively); NODATA = no release. Alone, or masked by
    /// `areas`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness_raster: Option<PathBuf>,
    /// Text attribute of the polygons of `areas` (one file) that splits them into release
    /// scenarios, one per value.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenario_attribute: Option<String>,
    /// The scenario to release, by name, when the scene has several.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenario: Option<String>,
    /// Inline release polygon, [[x, y], ...] in map coordinates (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polygon: Option<Vec<[f64; 2]>>,
    /// Slope-normal release thickness (m) for every polygon (overrides the attribute).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness_m: Option<f64>,
    /// Numeric attribute of the polygons holding their thickness (m), e.g. "thickness".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness_attribute: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inflow: Option<InflowCfg>,
}

/// An inflow hydrograph on the segment `from`–`to` (map coordinates, m).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InflowCfg {
    pub from: [f64; 2],
    pub to: [f64; 2],
    /// Flow depth of the inflow (m); speed = unit discharge / depth.
    pub depth_m: f64,
    /// Discharge per metre of segment (m²/s).
    pub unit_discharge_m2_s: f64,
    /// How long it flows (s).
    pub duration_s: f64,
    /// Flow direction as a map azimuth (degrees clockwise from north); default: normal to the
    /// segment, on its downhill side.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub azimuth_deg: Option<f64>,
}

/// Erodible snow cover: a constant or attribute depth inside polygons, or elevation bands.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErodibleCfg {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub areas: Option<PathBuf>,
    /// Slope-normal erodible depth (m) inside `areas` (or everywhere with no areas and no bands).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_attribute: Option<String>,
    /// Elevation bands: a cell takes the depth of the highest band whose `above_m` ≤ its elevation.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bands: Vec<Band>,
}

/// Secondary release areas (AvaFrame's `secRelArea`): polygons whose snow is released when the
/// flow first reaches them.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SecondaryCfg {
    /// Polygons: shapefile or GeoJSON.
    pub areas: PathBuf,
    /// Slope-normal thickness (m) of every area (overrides the attribute).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness_m: Option<f64>,
    /// Numeric attribute of the polygons holding their thickness (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness_attribute: Option<String>,
    /// Slope-normal flow depth (m) in any cell of an area that releases it. Default:
    /// `numerics.h_min_m`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trigger_depth_m: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Band {
    /// Lower elevation limit of the band (m a.s.l.).
    pub above_m: f64,
    /// Slope-normal erodible depth in the band (m).
    pub depth_m: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaterialCfg {
    /// Flow density ρ (kg/m³) for pressure ρU². Default 300.
    pub density_kg_m3: f64,
}

impl Default for MaterialCfg {
    fn default() -> Self {
        Self {
            density_kg_m3: 300.0,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputCfg {
    /// Raster format: "geotiff" (default) or "ascii".
    pub format: RasterFormat,
    /// Times (s) at which depth and speed fields are written.
    pub snapshots: Vec<f64>,
    /// Thalweg polyline file (shapefile or GeoJSON) for front position and runout: its lines
    /// joined end to end, turned to run downhill.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub thalweg: Option<PathBuf>,
    /// Inline thalweg [[x, y], ...]; synthetic terrains default to their centre line.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub thalweg_line: Option<Vec<[f64; 2]>>,
    /// Peak pressure (kPa) that defines the affected area and the runout. Default 1.
    pub pressure_threshold_kpa: f64,
    /// Half-width (m) of the corridor around the thalweg where runout is measured. Default 300.
    pub corridor_half_width_m: f64,
    /// Depth (m) above which a cell counts as reached (arrival time, front). Default 0.05.
    pub front_depth_m: f64,
}

impl Default for OutputCfg {
    fn default() -> Self {
        Self {
            format: RasterFormat::GeoTiff,
            snapshots: vec![],
            thalweg: None,
            thalweg_line: None,
            pressure_threshold_kpa: 1.0,
            corridor_half_width_m: 300.0,
            front_depth_m: 0.05,
        }
    }
}

/// A parameter override that cannot be applied; the message names the override.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum OverrideError {
    /// The text has no `=`.
    #[error("override `{0}` must look like key=value, e.g. friction.mu=0.2")]
    NotKeyValue(String),
    /// A part of the dotted key, before its last, names a value that is not a table.
    #[error("`{key}`: `{part}` is not a table")]
    NotATable { key: String, part: String },
}

/// Parses `key=value` overrides (`friction.mu=0.2`).
pub fn parse_override(s: &str) -> Result<(String, toml::Value), OverrideError> {
    let (k, v) = s
        .split_once('=')
        .ok_or_else(|| OverrideError::NotKeyValue(s.to_string()))?;
    let k = k.trim();
    let v = v.trim();
    let value = toml::from_str::<toml::Table>(&format!("x = {v}"))
        .ok()
        .and_then(|mut t| t.remove("x"))
        .unwrap_or_else(|| toml::Value::String(v.to_string()));
    Ok((k.to_string(), value))
}

/// Sets a dotted key in a TOML table; the key must already exist there, or be a documented
/// optional field of that table (checked when the result is deserialised).
pub fn set_dotted(
    root: &mut toml::Table,
    key: &str,
    value: toml::Value,
) -> Result<(), OverrideError> {
    let parts: Vec<&str> = key.split('.').collect();
    let mut t = root;
    for p in &parts[..parts.len() - 1] {
        t = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| OverrideError::NotATable {
                key: key.to_string(),
                part: p.to_string(),
            })?;
    }
    t.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// Reads a scene file, applies overrides, and checks its keys.
pub fn read_scene_file(
    path: &Path,
    overrides: &[(String, toml::Value)],
) -> Result<SceneFile, ConfigError> {
    let text = io::read_toml_text(path, "scene file")?;
    let mut table: toml::Table = io::parse_toml(path, &text)?;
    for (k, v) in overrides {
        set_dotted(&mut table, k, v.clone())
            .map_err(|m| FileError::invalid(path, m.to_string()))?;
    }
    let sf: SceneFile = table.try_into().map_err(|e: toml::de::Error| {
        if overrides.is_empty() {
            // Re-parse the text for an error with line and column.
            match io::parse_toml::<SceneFile>(path, &text) {
                Err(e2) => e2,
                Ok(_) => FileError::toml(path, e),
            }
        } else {
            FileError::invalid(path, format!("after overrides: {e}"))
        }
    })?;
    let base = path.parent().unwrap_or(Path::new("."));
    Ok(sf.absolutize(base))
}

/// `p` made absolute against `base` (the folder of the file that names it), with `.` and `..`
/// removed lexically so that messages show `/site/results/x`, not `/site/configs/../results/x`.
pub fn abs(base: &Path, p: &Path) -> PathBuf {
    use std::path::Component;
    let j = if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    };
    let j = std::path::absolute(&j).unwrap_or(j);
    let mut out = PathBuf::new();
    for c in j.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            c => out.push(c),
        }
    }
    out
}

/// An input file and the BLAKE3 of its contents (with its sidecars: [`io::input_digest`]):
/// what makes a changed file, under the same name, a different configuration.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputDigest {
    /// The key that names the file (`terrain.dem`, `release.areas`, `posterior.csv`, ...).
    pub key: String,
    pub path: PathBuf,
    pub blake3: String,
}

impl InputDigest {
    /// Digests the file at `path`, named by `key`.
    pub fn of(key: &str, path: &Path) -> Result<Self, IoError> {
        Ok(Self {
            key: key.to_string(),
            path: path.to_path_buf(),
            blake3: io::input_digest(path)?,
        })
    }
}

/// The digests as comment lines of a `*.resolved.toml` (`# input <key> blake3 <hex> <path>`).
pub fn digest_lines(inputs: &[InputDigest]) -> String {
    inputs
        .iter()
        .map(|d| {
            format!(
                "# input {} blake3 {} {}\n",
                d.key,
                d.blake3,
                d.path.display()
            )
        })
        .collect()
}

/// The first input of `now` whose contents differ from those in `then` (same key and path),
/// or that `then` does not have: a message naming the file, for a refused merge or resume.
pub fn changed_input(then: &[InputDigest], now: &[InputDigest]) -> Option<String> {
    for d in now {
        match then.iter().find(|t| t.key == d.key && t.path == d.path) {
            Some(t) if t.blake3 != d.blake3 => {
                return Some(format!(
                    "the contents of {} (`{}`) have changed (BLAKE3 {}… then, {}… now)",
                    d.path.display(),
                    d.key,
                    &t.blake3[..t.blake3.len().min(12)],
                    &d.blake3[..d.blake3.len().min(12)]
                ));
            }
            Some(_) => {}
            None => {
                return Some(format!(
                    "`{}` = {} was not an input then",
                    d.key,
                    d.path.display()
                ));
            }
        }
    }
    then.iter()
        .find(|t| !now.iter().any(|d| d.key == t.key && d.path == t.path))
        .map(|t| format!("`{}` = {} is no longer an input", t.key, t.path.display()))
}

/// Largest release or erodible thickness accepted (m, slope-normal): ten times the deepest
/// release of record; more is a unit or attribute error.
pub const MAX_THICKNESS_M: f64 = 100.0;

impl SceneFile {
    /// The files the scene reads, by the key that names them.
    pub fn input_files(&self) -> Vec<(&'static str, &Path)> {
        let mut v: Vec<(&'static str, &Path)> = Vec::new();
        if let Some(p) = &self.terrain.dem {
            v.push(("terrain.dem", p));
        }
        if let Some(l) = &self.release.areas {
            for p in l.paths() {
                v.push(("release.areas", p));
            }
        }
        if let Some(p) = &self.release.thickness_raster {
            v.push(("release.thickness_raster", p));
        }
        if let Some(s) = &self.secondary_release {
            v.push(("secondary_release.areas", &s.areas));
        }
        if let Some(p) = self.erodible.as_ref().and_then(|e| e.areas.as_ref()) {
            v.push(("erodible.areas", p));
        }
        if let Some(p) = &self.output.thalweg {
            v.push(("output.thalweg", p));
        }
        for r in &self.resistance {
            v.push(("resistance.areas", &r.areas));
        }
        for d in &self.dam {
            v.push(("dam.lines", &d.lines));
        }
        v
    }

    /// The content digests of [`SceneFile::input_files`].
    pub fn input_digests(&self) -> Result<Vec<InputDigest>, ConfigError> {
        self.input_files()
            .into_iter()
            .map(|(k, p)| InputDigest::of(k, p).map_err(ConfigError::from))
            .collect()
    }

    fn absolutize(mut self, base: &Path) -> Self {
        let fix = |p: &mut Option<PathBuf>| {
            if let Some(q) = p {
                *q = abs(base, q);
            }
        };
        fix(&mut self.terrain.dem);
        if let Some(l) = &mut self.release.areas {
            for p in l.paths_mut() {
                *p = abs(base, p);
            }
        }
        fix(&mut self.release.thickness_raster);
        if let Some(s) = &mut self.secondary_release {
            s.areas = abs(base, &s.areas);
        }
        if let Some(e) = &mut self.erodible {
            fix(&mut e.areas);
        }
        fix(&mut self.output.thalweg);
        for r in &mut self.resistance {
            r.areas = abs(base, &r.areas);
        }
        for d in &mut self.dam {
            d.lines = abs(base, &d.lines);
        }
        self
    }

    /// The scene as TOML, every default written out.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self)
            .unwrap_or_else(|e| format!("# could not serialise the scene: {e}\n"))
    }

    /// Checks the physics sections (friction, numerics, material, snow, erosion, deposition),
    /// the ones that build no array.
    fn check_physics(&self, path: &Path) -> Result<(), ConfigError> {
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

    /// What the release and secondary-release sections build on the DEM (dams burnt in):
    /// the release depth and outline, the inflow, the secondary areas; refused when nothing
    /// is released.
    fn released(&self, path: &Path, dem: &Raster<f64>) -> Result<Released, ConfigError> {
        let (depth, outline, warnings) = self.release(path, dem)?;
        let inflow = match &self.release.inflow {
            None => None,
            Some(c) => Some(self.inflow(path, dem, c)?),
        };
        let secondary = self.secondary(path, dem, &depth)?;
        if depth.iter().all(|d| *d == 0.0)
            && outline.is_empty()
            && self.release.thickness_raster.is_none()
            && inflow.is_none()
        {
            return Err(FileError::invalid(
                path,
                "release: nothing is released; give `areas`, `polygon` or `inflow`",
            )
            .into());
        }
        Ok(Released {
            depth,
            outline,
            warnings,
            inflow,
            secondary,
        })
    }

    /// Checks the output section's thresholds and snapshot times.
    fn check_output(&self, path: &Path) -> Result<(), ConfigError> {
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

    /// The release scenarios of the scene: one per file of `release.areas`, or with
    /// `release.scenario_attribute` one per value of that attribute in its one file; a scene
    /// without `areas` has one, unnamed. Names are checked to be distinct as folder names.
    pub fn release_scenarios(&self, path: &Path) -> Result<Vec<Scenario>, ConfigError> {
        let r = &self.release;
        let Some(areas) = &r.areas else {
            if r.scenario_attribute.is_some() || r.scenario.is_some() {
                return Err(FileError::invalid(
                    path,
                    "release.scenario_attribute and release.scenario need release.areas (a polygon file)",
                )
                .into());
            }
            return Ok(vec![Scenario {
                name: String::new(),
                folder: String::new(),
                file: 0,
                value: None,
            }]);
        };
        let files = areas.paths();
        if files.is_empty() {
            return Err(FileError::invalid(
                path,
                "release.areas is an empty list; name at least one polygon file",
            )
            .into());
        }
        let mut out: Vec<Scenario> = Vec::new();
        match &r.scenario_attribute {
            Some(attr) => {
                if files.len() > 1 {
                    return Err(FileError::invalid(
                        path,
                        "release.scenario_attribute splits one file into scenarios; with a list of files in release.areas each file is a scenario already: give one file, or drop the attribute",
                    )
                    .into());
                }
                let labels = io::read_polygon_labels(&files[0], attr)?;
                for (k, l) in labels.into_iter().enumerate() {
                    let Some(l) = l else {
                        return Err(FileError::invalid(
                            path,
                            format!(
                                "release.scenario_attribute: polygon {k} of {} has no value for `{attr}`; give every polygon a scenario name",
                                files[0].display()
                            ),
                        )
                        .into());
                    };
                    if !out.iter().any(|s| s.name == l) {
                        out.push(Scenario {
                            folder: folder_name(&l),
                            name: l,
                            file: 0,
                            value: None,
                        });
                    }
                }
                for s in &mut out {
                    s.value = Some(s.name.clone());
                }
            }
            None => {
                for (k, f) in files.iter().enumerate() {
                    let name = f
                        .file_stem()
                        .map(|s| s.to_string_lossy().to_string())
                        .unwrap_or_default();
                    if let Some(o) = out.iter().find(|s| s.name == name) {
                        return Err(FileError::invalid(
                            path,
                            format!(
                                "release.areas: {} and {} make two scenarios with the same name `{name}`; rename one file",
                                files[o.file].display(),
                                f.display()
                            ),
                        )
                        .into());
                    }
                    out.push(Scenario {
                        folder: folder_name(&name),
                        name,
                        file: k,
                        value: None,
                    });
                }
            }
        }
        for (k, s) in out.iter().enumerate() {
            if s.folder.is_empty() {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "release scenario {:?} has no name a folder can take; rename it",
                        s.name
                    ),
                )
                .into());
            }
            // Each scenario runs into OUT/<folder>, beside the files the scenarios run writes
            // there itself: a folder of such a name fails only once every scenario has run.
            if let Some(own) = io::outdir::SCENARIOS
                .owns
                .iter()
                .find(|o| o.eq_ignore_ascii_case(&s.folder))
            {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "release scenario {:?} would run into the folder `{}`, the name of the file `{own}` that the run writes beside the scenarios' folders ({}); rename the release file (or its scenario)",
                        s.name,
                        s.folder,
                        io::outdir::SCENARIOS.owns.join(", ")
                    ),
                )
                .into());
            }
            if let Some(o) = out[..k].iter().find(|o| o.folder == s.folder) {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "release scenarios {:?} and {:?} have the same folder name `{}`; rename one",
                        o.name, s.name, s.folder
                    ),
                )
                .into());
            }
        }
        Ok(out)
    }

    /// The scenario this scene releases: the one `release.scenario` names, or the only one.
    fn chosen_scenario(&self, path: &Path) -> Result<Scenario, ConfigError> {
        let mut all = self.release_scenarios(path)?;
        let names = || {
            all.iter()
                .map(|s| s.folder.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        match &self.release.scenario {
            Some(n) => match all.iter().position(|s| &s.name == n || &s.folder == n) {
                Some(k) => Ok(all.swap_remove(k)),
                None => Err(FileError::invalid(
                    path,
                    format!(
                        "release.scenario = {n:?} is none of the scene's release scenarios ({}); name one of them",
                        names()
                    ),
                )
                .into()),
            },
            None if all.len() > 1 => Err(FileError::invalid(
                path,
                format!(
                    "release: the scene has {} release scenarios ({}); `granava run` runs each into its own folder, but this needs one: set release.scenario = \"{}\" in the scene, or pass --set release.scenario={}",
                    all.len(),
                    names(),
                    all[0].folder,
                    all[0].folder
                ),
            )
            .into()),
            None => Ok(all.swap_remove(0)),
        }
    }

    /// The release depth (slope-normal, m) per cell, the release outlines, and the warnings:
    /// polygons with a thickness, a thickness raster alone, or a raster masked by polygons.
    fn release(&self, path: &Path, dem: &Raster<f64>) -> Result<ReleaseArrays, ConfigError> {
        let r = &self.release;
        let Some(raster) = &r.thickness_raster else {
            let polys = self.release_polygons(path, dem)?;
            let warnings = release_warnings(path, &dem.geom, &polys);
            let (depth, outline) = burn_release(path, dem, &polys)?;
            return Ok((depth, outline, warnings));
        };
        if r.thickness_m.is_some() || r.thickness_attribute.is_some() {
            return Err(FileError::invalid(
                path,
                "release: give the thickness once: `thickness_raster`, or `thickness_m`/`thickness_attribute`, not both",
            )
            .into());
        }
        let (mut depth, mut warnings) = thickness_raster(path, dem, raster)?;
        let mut outline = Vec::new();
        if r.areas.is_some() || r.polygon.is_some() {
            // The polygons mask the raster: burn them with thickness 1 for their cells.
            let polys = self.release_polygons(path, dem)?;
            warnings.extend(release_warnings(path, &dem.geom, &polys));
            let (mask, o) = burn_release(path, dem, &polys)?;
            for (d, m) in depth.iter_mut().zip(&mask) {
                *d *= m;
            }
            outline = o;
        }
        if depth.iter().all(|d| *d == 0.0) {
            warnings.push(format!(
                "{}: release.thickness_raster {} releases nothing{}",
                path.display(),
                raster.display(),
                if outline.is_empty() {
                    ""
                } else {
                    " inside release.areas"
                }
            ));
        }
        Ok((depth, outline, warnings))
    }

    /// The release polygons of the chosen scenario (from a file or inline), each with its
    /// thickness (1 with a thickness raster: a mask) and a name for error messages.
    fn release_polygons(
        &self,
        path: &Path,
        dem: &Raster<f64>,
    ) -> Result<Vec<(Polygon, f64, String)>, ConfigError> {
        let r = &self.release;
        let mut polys: Vec<(Polygon, f64, String)> = Vec::new();
        if r.areas.is_some() && r.polygon.is_some() {
            return Err(FileError::invalid(
                path,
                "release: give either `areas` (a file) or `polygon` (inline), not both",
            )
            .into());
        }
        let masked = r.thickness_raster.is_some();
        let scenario = self.chosen_scenario(path)?;
        if let Some(list) = &r.areas {
            let areas = &list.paths()[scenario.file];
            let attr = if r.thickness_m.is_some() || masked {
                None
            } else {
                r.thickness_attribute.as_deref()
            };
            if r.thickness_m.is_none() && attr.is_none() && !masked {
                return Err(FileError::invalid(
                    path,
                    "release: set `thickness_m`, `thickness_attribute` or `thickness_raster` for the release areas",
                )
                .into());
            }
            let layer = io::read_polygons(areas, attr)?;
            check_crs(path, dem, areas, layer.crs_wkt.as_deref())?;
            let labels = match (&scenario.value, &r.scenario_attribute) {
                (Some(_), Some(a)) => Some(io::read_polygon_labels(areas, a)?),
                _ => None,
            };
            for (k, p) in layer.polygons.into_iter().enumerate() {
                if let Some(l) = &labels
                    && l.get(k).cloned().flatten() != scenario.value
                {
                    continue;
                }
                let th = match (r.thickness_m, masked) {
                    (_, true) => 1.0,
                    (Some(t), false) => t,
                    (None, false) => layer.values.get(k).copied().flatten().ok_or_else(|| {
                        FileError::invalid(path, format!("release: polygon {k} of {} has no value for the thickness attribute", areas.display()))
                    })?,
                };
                polys.push((p, th, format!("polygon {k} of {}", areas.display())));
            }
        } else if let Some(ring) = &r.polygon {
            // Fewer than three corners is no outline at all, not a question of cell size.
            if ring.len() < 3 {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "release.polygon has {} vertices; an outline needs at least 3 [x, y] corners in the DEM's coordinates (m), e.g. polygon = [[x1, y1], [x2, y2], [x3, y3]]",
                        ring.len()
                    ),
                )
                .into());
            }
            finite_points(path, "release.polygon", ring)?;
            let th = match (r.thickness_m, masked) {
                (_, true) => 1.0,
                (Some(t), false) => t,
                (None, false) => {
                    return Err(FileError::invalid(
                        path,
                        "release.thickness_m (or thickness_raster) is required with an inline release.polygon",
                    )
                    .into());
                }
            };
            polys.push((
                Polygon {
                    rings: vec![ring.iter().map(|p| (p[0], p[1])).collect()],
                },
                th,
                "release.polygon".into(),
            ));
        }
        Ok(polys)
    }

    /// The secondary release areas, refused where they overlap the primary release or each
    /// other.
    fn secondary(
        &self,
        path: &Path,
        dem: &Raster<f64>,
        primary: &[f64],
    ) -> Result<Vec<SecondaryRelease>, ConfigError> {
        let Some(s) = &self.secondary_release else {
            return Ok(Vec::new());
        };
        let key = "secondary_release";
        let attr = if s.thickness_m.is_some() {
            None
        } else {
            s.thickness_attribute.as_deref()
        };
        if s.thickness_m.is_none() && attr.is_none() {
            return Err(FileError::invalid(
                path,
                format!("{key}: set `thickness_m` or `thickness_attribute` for the areas"),
            )
            .into());
        }
        let trigger = s.trigger_depth_m.unwrap_or(self.numerics.h_min_m);
        if !(trigger.is_finite() && trigger > 0.0 && trigger < MAX_THICKNESS_M) {
            return Err(FileError::invalid(
                path,
                format!(
                    "{key}.trigger_depth_m must be a slope-normal depth in (0, {MAX_THICKNESS_M}) m, got {trigger}"
                ),
            )
            .into());
        }
        let layer = io::read_polygons(&s.areas, attr)?;
        check_crs(path, dem, &s.areas, layer.crs_wkt.as_deref())?;
        let file = s.areas.display();
        let mut owner: Vec<Option<usize>> = vec![None; dem.geom.len()];
        let mut out = Vec::new();
        for (k, p) in layer.polygons.into_iter().enumerate() {
            let th = match s.thickness_m {
                Some(t) => t,
                None => layer.values.get(k).copied().flatten().ok_or_else(|| {
                    FileError::invalid(
                        path,
                        format!(
                            "{key}: polygon {k} of {file} has no value for the thickness attribute"
                        ),
                    )
                })?,
            };
            let what = format!("{key} polygon {k} of {file}");
            // burn_release checks the thickness, NODATA cells and cells covered.
            let poly = [(p, th, what.clone())];
            let (depth, _) = burn_release(path, dem, &poly)?;
            let [(p, ..)] = poly;
            let mut cells = Vec::new();
            let mut overlap = 0usize;
            for (c, inside) in rasterize(&dem.geom, std::slice::from_ref(&p))
                .iter()
                .enumerate()
            {
                if !*inside {
                    continue;
                }
                if primary[c] > 0.0 {
                    overlap += 1;
                }
                if let Some(o) = owner[c] {
                    return Err(FileError::invalid(
                        path,
                        format!(
                            "{key}: polygons {o} and {k} of {file} overlap; an area's snow can be released once: merge or separate them"
                        ),
                    )
                    .into());
                }
                owner[c] = Some(k);
                if depth[c] > 0.0 {
                    cells.push((c, depth[c]));
                }
            }
            if overlap > 0 {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "{what} overlaps the primary release ({overlap} cells); snow already released cannot be released again: move the area outside the release or remove it from one of them"
                    ),
                )
                .into());
            }
            out.push(SecondaryRelease {
                name: format!(
                    "polygon {k} of {}",
                    s.areas
                        .file_name()
                        .map(|n| n.to_string_lossy().to_string())
                        .unwrap_or_default()
                ),
                cells,
                trigger_depth_m: trigger,
                outline: p,
            });
        }
        Ok(out)
    }

    /// The profile line: from `output.thalweg` (a file), `output.thalweg_line`, or the
    /// terrain's own; at least two distinct points.
    fn thalweg(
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

    fn terrain_raster(&self, path: &Path) -> Result<(Raster<f64>, Option<Polyline>), ConfigError> {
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
    fn check_grid(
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

    fn inflow(&self, path: &Path, dem: &Raster<f64>, c: &InflowCfg) -> Result<Inflow, ConfigError> {
        let g = &dem.geom;
        for (k, v) in [
            ("depth_m", c.depth_m),
            ("unit_discharge_m2_s", c.unit_discharge_m2_s),
            ("duration_s", c.duration_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(FileError::invalid(
                    path,
                    format!("release.inflow.{k} must be positive, got {v}"),
                )
                .into());
            }
        }
        finite_points(path, "release.inflow.from", &[c.from])?;
        finite_points(path, "release.inflow.to", &[c.to])?;
        let (ax, ay) = (c.from[0], c.from[1]);
        let (bx, by) = (c.to[0], c.to[1]);
        let width = ((bx - ax).powi(2) + (by - ay).powi(2)).sqrt();
        if width <= 0.0 {
            return Err(FileError::invalid(
                path,
                "release.inflow: `from` and `to` are the same point",
            )
            .into());
        }
        // Length of the segment in each cell, by fine sampling (exact sums: each sample carries
        // width/ns, so the lengths add up to the width).
        let ns = ((width / g.cell) * 40.0).ceil().max(40.0) as usize;
        let mut acc: std::collections::BTreeMap<usize, f64> = Default::default();
        for k in 0..ns {
            let s = (k as f64 + 0.5) / ns as f64;
            let (x, y) = (ax + s * (bx - ax), ay + s * (by - ay));
            let Some((i, j)) = g.cell_of(x, y) else {
                return Err(FileError::invalid(
                    path,
                    format!("release.inflow: the segment leaves the DEM at ({x:.1}, {y:.1})"),
                )
                .into());
            };
            let cidx = g.idx(i, j);
            if !dem.data[cidx].is_finite() {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "release.inflow: the segment crosses a NODATA cell at ({x:.1}, {y:.1})"
                    ),
                )
                .into());
            }
            *acc.entry(cidx).or_default() += width / ns as f64;
        }
        let direction = match c.azimuth_deg {
            Some(az) => {
                let a = az.to_radians();
                (a.sin(), a.cos())
            }
            None => {
                let (nx, ny) = (-(by - ay) / width, (bx - ax) / width);
                let (mx, my) = ((ax + bx) / 2.0, (ay + by) / 2.0);
                let z_at = |x: f64, y: f64| {
                    g.cell_of(x, y)
                        .map(|(i, j)| dem.get(i, j))
                        .filter(|z| z.is_finite())
                };
                let plus = z_at(mx + nx * g.cell, my + ny * g.cell);
                let minus = z_at(mx - nx * g.cell, my - ny * g.cell);
                match (plus, minus) {
                    (Some(p), Some(m)) if m < p => (-nx, -ny),
                    (None, Some(_)) => (-nx, -ny),
                    _ => (nx, ny),
                }
            }
        };
        Ok(Inflow {
            cells: acc.into_iter().collect(),
            width_m: width,
            depth_m: c.depth_m,
            unit_discharge_m2_s: c.unit_discharge_m2_s,
            duration_s: c.duration_s,
            direction,
            segment: [(ax, ay), (bx, by)],
        })
    }

    fn erodible(&self, path: &Path, dem: &Raster<f64>) -> Result<Vec<f64>, ConfigError> {
        let n = dem.geom.len();
        let Some(e) = &self.erodible else {
            return Ok(vec![0.0; n]);
        };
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
        let by_band = |z: f64| bands.iter().find(|b| z >= b.above_m).map(|b| b.depth_m);
        let mut out = vec![0.0; n];
        let area_depth: Option<Vec<Option<f64>>> = match &e.areas {
            None => None,
            Some(f) => {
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
                Some(d)
            }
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
/// The release depth (slope-normal, m) per cell, the release outlines, and the warnings.
type ReleaseArrays = (Vec<f64>, Vec<Polygon>, Vec<String>);

/// The scene's parts that its release sections build (`SceneFile::released`).
struct Released {
    depth: Vec<f64>,
    outline: Vec<Polygon>,
    warnings: Vec<String>,
    inflow: Option<Inflow>,
    secondary: Vec<SecondaryRelease>,
}

/// A release scenario of a scene (see [`SceneFile::release_scenarios`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Scenario {
    /// The file stem or attribute value ("" for a scene without release files).
    pub name: String,
    /// `name` as a folder name: characters other than letters, digits, `-`, `_` and `.`
    /// replaced by `_`.
    pub folder: String,
    /// Which file of `release.areas`.
    pub file: usize,
    /// The value of `release.scenario_attribute` its polygons have.
    pub value: Option<String>,
}

/// `name` made a folder name: letters, digits, `-`, `_` and `.` kept, the rest `_`, no leading
/// dot (a hidden folder, or `..`).
pub fn folder_name(name: &str) -> String {
    let s: String = name
        .trim()
        .chars()
        .map(|c| {
            if c.is_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    s.trim_start_matches('.').to_string()
}

/// The slope-normal release thickness (m) of `file` on the DEM's cells (remapped
/// conservatively: [`granava_core::terrain::regrid_conservative`]; NODATA is no release), with the
/// warnings about snow that falls off the DEM; refuses negative or unphysical values, another
/// CRS and a raster that misses the DEM.
fn thickness_raster(
    path: &Path,
    dem: &Raster<f64>,
    file: &Path,
) -> Result<(Vec<f64>, Vec<String>), ConfigError> {
    let key = "release.thickness_raster";
    let r = io::read_raster(file)?;
    check_crs(path, dem, file, r.geom.crs_wkt.as_deref())?;
    let g = &r.geom;
    if let Some(c) = r
        .data
        .iter()
        .position(|v| v.is_finite() && !(0.0..=MAX_THICKNESS_M).contains(v))
    {
        let (i, j) = (c % g.ncols, c / g.ncols);
        return Err(FileError::invalid(
            path,
            format!(
                "{key}: {} has thickness {} m at row {}, column {} (counting from 1 at the top left); a release thickness is slope-normal metres in [0, {MAX_THICKNESS_M}] (NODATA where nothing is released): check the unit and the NODATA value",
                file.display(),
                r.data[c],
                g.nrows - j,
                i + 1
            ),
        )
        .into());
    }
    let d = &dem.geom;
    let overlaps =
        g.x_max() > d.x_min && g.x_min < d.x_max() && g.y_max() > d.y_min && g.y_min < d.y_max();
    if !overlaps {
        return Err(FileError::invalid(
            path,
            format!(
                "{key}: {} (x {:.1}..{:.1}, y {:.1}..{:.1}) does not overlap the DEM (x {:.1}..{:.1}, y {:.1}..{:.1}); check its coordinates and CRS",
                file.display(),
                g.x_min,
                g.x_max(),
                g.y_min,
                g.y_max(),
                d.x_min,
                d.x_max(),
                d.y_min,
                d.y_max()
            ),
        )
        .into());
    }
    let mut depth = granava_core::terrain::regrid_conservative(&r, d);
    let mut warnings = Vec::new();
    let src_volume: f64 = r.data.iter().filter(|v| v.is_finite()).sum::<f64>() * g.cell_area();
    let mut off_terrain = 0.0;
    for (t, z) in depth.iter_mut().zip(&dem.data) {
        if !z.is_finite() {
            off_terrain += *t;
            *t = 0.0;
        }
    }
    let off_terrain = off_terrain * d.cell_area();
    let on_dem: f64 = depth.iter().sum::<f64>() * d.cell_area();
    let lost = src_volume - on_dem;
    // The remap conserves volume to round-off: more missing is snow outside the DEM.
    if lost > 1e-9 * src_volume.max(1e-300) {
        warnings.push(format!(
            "{}: {key} {} holds {src_volume:.1} m³ (slope-normal thickness × area), of which {lost:.1} m³ lie outside the DEM or on its NODATA cells ({off_terrain:.1} m³) and are not released",
            path.display(),
            file.display()
        ));
    }
    Ok((depth, warnings))
}

/// Rasterises the release polygons in order into the release depth and outline, refusing a
/// negative thickness, a polygon on NODATA cells and one that covers no cell.
fn burn_release(
    path: &Path,
    dem: &Raster<f64>,
    polys: &[(Polygon, f64, String)],
) -> Result<(Vec<f64>, Vec<Polygon>), ConfigError> {
    let geom = &dem.geom;
    let mut release_depth = vec![0.0; geom.len()];
    let mut outline = Vec::new();
    for (p, th, what) in polys {
        if !(th.is_finite() && (0.0..=MAX_THICKNESS_M).contains(th)) {
            return Err(FileError::invalid(
                path,
                format!(
                    "release thickness of {what} is {th} m; it must be in [0, {MAX_THICKNESS_M}] m (slope-normal); check the unit and the attribute"
                ),
            )
            .into());
        }
        let mask = rasterize(geom, std::slice::from_ref(p));
        let mut cells = 0usize;
        let mut nodata = 0usize;
        for (c, inside) in mask.iter().enumerate() {
            if *inside {
                if dem.data[c].is_finite() {
                    cells += 1;
                    release_depth[c] = *th;
                } else {
                    nodata += 1;
                }
            }
        }
        if nodata > 0 {
            return Err(FileError::invalid(
                path,
                format!(
                    "release {what} covers {nodata} NODATA cells of the DEM; move it onto the terrain or fill the DEM"
                ),
            ).into());
        }
        if cells == 0 {
            let (x0, y0, x1, y1) = p.bbox().unwrap_or_default();
            let overlaps =
                x1 >= geom.x_min && x0 <= geom.x_max() && y1 >= geom.y_min && y0 <= geom.y_max();
            let why = if overlaps {
                // Inside the extent but between cell centres: the grid is too coarse for it.
                format!(
                    "lies inside the DEM but contains no cell centre of its {} m cells; use smaller cells (terrain.resample_m or terrain.synthetic.cell_m) or a larger release",
                    geom.cell
                )
            } else {
                "lies outside the DEM; check its coordinates and CRS".to_string()
            };
            return Err(FileError::invalid(
                path,
                format!(
                    "release {what} (x {x0:.1}..{x1:.1}, y {y0:.1}..{y1:.1}) covers no cell of the DEM (x {:.1}..{:.1}, y {:.1}..{:.1}): it {why}",
                    geom.x_min,
                    geom.x_max(),
                    geom.y_min,
                    geom.y_max()
                ),
            ).into());
        }
        outline.push(p.clone());
    }
    Ok((release_depth, outline))
}

/// The fewest cells a terrain grid may have across either direction (`check_grid`).
const MIN_GRID_CELLS: usize = 3;

/// Refuses a non-finite coordinate (TOML's `nan` and `inf` are numbers) in the inline points
/// of `key`: a NaN vertex would make every cell's inside test fail or pass.
fn finite_points(path: &Path, key: &str, pts: &[[f64; 2]]) -> Result<(), ConfigError> {
    match pts
        .iter()
        .position(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        Some(k) => Err(FileError::invalid(
            path,
            format!(
                "{key}: point {k} (counting from 0) is [{}, {}]; every coordinate must be a finite map coordinate (m)",
                pts[k][0], pts[k][1]
            ),
        )
        .into()),
        None => Ok(()),
    }
}

/// Warnings about release polygons that are accepted but probably not meant: a ring that
/// crosses itself (its inside is then the even–odd rule's, not what was drawn) and a zero
/// thickness (nothing is released there).
fn release_warnings(
    path: &Path,
    geom: &granava_core::terrain::GridGeom,
    polys: &[(Polygon, f64, String)],
) -> Vec<String> {
    let mut w = Vec::new();
    for (p, th, what) in polys {
        // Past the DEM's edge nothing is released, as the thickness raster's path says too.
        let (x0, y0, x1, y1) = p.bbox().unwrap_or_default();
        if x0 < geom.x_min || y0 < geom.y_min || x1 > geom.x_max() || y1 > geom.y_max() {
            let cells = rasterize(geom, std::slice::from_ref(p))
                .iter()
                .filter(|m| **m)
                .count();
            let (inside, area) = (cells as f64 * geom.cell_area(), p.area());
            if inside < 0.99 * area {
                w.push(format!(
                    "{}: release {what} reaches past the DEM's edge (x {x0:.1}..{x1:.1}, y {y0:.1}..{y1:.1}; the DEM x {:.1}..{:.1}, y {:.1}..{:.1}): only about {inside:.0} of its {area:.0} m² are on the terrain and released ({:.0} m³ at {th} m are not). Extend the DEM or redraw the release",
                    path.display(),
                    geom.x_min,
                    geom.x_max(),
                    geom.y_min,
                    geom.y_max(),
                    (area - inside) * th
                ));
            }
        }
        if let Some((x, y)) = p.self_intersection() {
            w.push(format!(
                "{}: release {what} crosses itself near ({x:.1}, {y:.1}); only the parts inside by the even–odd rule are released. Redraw it as a simple polygon (QGIS: Vector › Geometry Tools › Check Validity)",
                path.display()
            ));
        }
        if *th == 0.0 {
            w.push(format!(
                "{}: release {what} has thickness 0 m, so it releases nothing",
                path.display()
            ));
        }
    }
    w
}

fn check_crs(
    scene: &Path,
    dem: &Raster<f64>,
    file: &Path,
    crs: Option<&str>,
) -> Result<(), ConfigError> {
    if let (Some(a), Some(b)) = (dem.geom.crs_wkt.as_deref(), crs)
        && !io::crs_equivalent(a, b)
    {
        let name = |w: &str| w.split('"').nth(1).unwrap_or("?").to_string();
        return Err(FileError::invalid(
            scene,
            format!(
                "{} is in CRS \"{}\" but the DEM is in \"{}\"; reproject one of them (e.g. in QGIS) so both use the same CRS",
                file.display(),
                name(b),
                name(a)
            ),
        ).into());
    }
    Ok(())
}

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

/// A scene read and resolved once, from which variants by overrides are made without reading
/// its files again where that is possible: calibrations and ensembles run hundreds of
/// variants of one scene that differ only in their physics.
#[derive(Clone, Debug)]
pub struct SceneBase {
    /// The scene file.
    pub path: PathBuf,
    pub file: SceneFile,
    pub scene: Scene,
    /// The contents of the files the scene reads.
    pub inputs: Vec<InputDigest>,
    /// What [`SceneFile::resolve_with_warnings`] warned about.
    pub warnings: Vec<String>,
}

impl SceneBase {
    /// Reads and resolves the scene at `path` with no overrides.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let file = read_scene_file(path, &[])?;
        let (scene, warnings) = file.resolve_with_warnings(path)?;
        Self::new(path, file, scene, warnings)
    }

    /// A base from a scene already resolved from `file` (digesting its input files).
    pub fn new(
        path: &Path,
        file: SceneFile,
        scene: Scene,
        warnings: Vec<String>,
    ) -> Result<Self, ConfigError> {
        Ok(Self {
            path: path.to_path_buf(),
            inputs: file.input_digests()?,
            file,
            scene,
            warnings,
        })
    }

    /// The scene with `overrides`, as `load_scene` would give it. When the overrides leave
    /// every section that builds arrays as it is (terrain, release, erodible, output,
    /// resistance, dam), the
    /// base's arrays are reused and only the physics sections (friction, numerics, material,
    /// snow, erosion, deposition) are taken from the overridden file, after the same checks
    /// `resolve` makes. When they change only the release sections (a calibrated or sampled
    /// release thickness), the release is built again on the base's DEM (dams burnt in) and
    /// the DEM, its resampling, the erodible depth and the thalweg coordinates are reused.
    /// Otherwise the variant is resolved from its files.
    pub fn variant(
        &self,
        overrides: &[(String, toml::Value)],
    ) -> Result<(SceneFile, Scene), ConfigError> {
        let sf = read_scene_file(&self.path, overrides)?;
        let sc = self.resolve_variant(&sf)?;
        Ok((sf, sc))
    }

    /// The scene of `sf`, a reading of this base's file with overrides, by the rules of
    /// [`SceneBase::variant`]: for a caller that reports the reading's errors apart from the
    /// resolution's.
    pub fn resolve_variant(&self, sf: &SceneFile) -> Result<Scene, ConfigError> {
        let base = &self.file;
        let ground_same = section(&sf.terrain) == section(&base.terrain)
            && section(&sf.erodible) == section(&base.erodible)
            && section(&sf.output) == section(&base.output)
            && sf.resistance == base.resistance
            && sf.dam == base.dam;
        let release_same = section(&sf.release) == section(&base.release)
            && section(&sf.secondary_release) == section(&base.secondary_release);
        if !ground_same {
            return sf.resolve(&self.path);
        }
        sf.check_physics(&self.path)?;
        let mut sc = self.scene.clone();
        if !release_same {
            let rel = sf.released(&self.path, &sc.dem)?;
            sc.release_depth = rel.depth;
            sc.release_outline = rel.outline;
            sc.secondary = rel.secondary;
            sc.inflow = rel.inflow;
        }
        sc.friction = sf.friction.clone();
        sc.numerics = sf.numerics.clone();
        sc.density_kg_m3 = sf.material.density_kg_m3;
        sc.snow = sf.snow.clone();
        sc.erosion = sf.erosion.clone();
        sc.deposition = sf.deposition.clone();
        sc.resolve_friction();
        Ok(sc)
    }
}

/// A scene section in TOML form, for comparing sections.
fn section<T: Serialize>(v: &T) -> Option<toml::Value> {
    toml::Value::try_from(v).ok()
}

/// The parts of a thalweg file joined into one line, in file order: each next part continues
/// from the end of the line so far (within one cell), drawn either way; parts that do not meet
/// are refused with where the gap is.
fn join_parts(parts: Vec<Polyline>, cell_m: f64) -> Result<Polyline, String> {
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
fn crosses_the_dem(line: &Polyline, dem: &Raster<f64>) -> bool {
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
fn end_elevation(line: &Polyline, dem: &Raster<f64>, last: bool) -> f64 {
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

#[cfg(test)]
mod tests {
    use super::*;
    use granava_core::terrain::GridGeom;

    /// Row by row, the thalweg coordinates are the per-cell projections bit for bit: a zigzag
    /// line crossing the grid diagonally and leaving it, with NODATA cells, for corridors from
    /// under a cell to wider than the grid.
    #[test]
    fn thalweg_coordinates_are_the_per_cell_projections() {
        let g = GridGeom::new(60, 45, 100.0, 200.0, 2.0);
        let mut dem = Raster::filled(g.clone(), 1.0);
        for c in (0..g.len()).step_by(7) {
            dem.data[c] = f64::NAN;
        }
        let line = Polyline {
            points: vec![
                (90.0, 190.0),
                (130.0, 230.0),
                (125.0, 231.0),
                (190.0, 260.0),
                (250.0, 250.0),
            ],
        };
        for half_width in [0.7, 7.0, 25.0, 500.0] {
            let rows = thalweg_coordinates(&dem, &line, half_width);
            let mut inside = 0;
            for j in 0..g.nrows {
                for i in 0..g.ncols {
                    let (x, y) = g.center(i, j);
                    let one = line
                        .project_within(x, y, half_width)
                        .filter(|(_, d)| *d <= half_width && dem.get(i, j).is_finite())
                        .map_or(f64::NAN, |(s, _)| s);
                    let c = g.idx(i, j);
                    assert_eq!(rows[c].to_bits(), one.to_bits(), "cell ({i}, {j})");
                    inside += usize::from(one.is_finite());
                }
            }
            assert!(
                inside > 0 && inside < g.len(),
                "{half_width}: {inside} cells"
            );
        }
    }
}
