//! The scene file as written: its serde types (unknown keys refused), how it is read with
//! overrides and its paths made absolute, and the digests of the input files it names.

use super::{ConfigError, DamCfg, ResistanceCfg, abs, set_dotted};
use crate::io;
use crate::io::{FileError, IoError, RasterFormat};
use granava_core::physics::Friction;
use granava_core::physics::processes::{Deposition, Erosion, Snow};
use granava_core::scene::Numerics;
use granava_core::terrain::Synthetic;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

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

/// Reads a scene file, applies overrides, and checks its keys.
pub fn read_scene_file(
    path: &Path,
    overrides: &[(String, toml::Value)],
) -> Result<SceneFile, ConfigError> {
    let text = io::read_toml_text(path, "scene file")?;
    let table: toml::Table = io::parse_toml(path, &text)?;
    scene_file_from(path, table, overrides, Some(&text))
}

/// The scene file of `table` (the TOML of the scene file at `path`) with `overrides` set, its
/// keys checked and its paths made absolute. `text`, the file's text when at hand, gives an
/// error without overrides its line and column.
pub(super) fn scene_file_from(
    path: &Path,
    mut table: toml::Table,
    overrides: &[(String, toml::Value)],
    text: Option<&str>,
) -> Result<SceneFile, ConfigError> {
    for (k, v) in overrides {
        set_dotted(&mut table, k, v.clone())
            .map_err(|m| FileError::invalid(path, m.to_string()))?;
    }
    let sf: SceneFile = table.try_into().map_err(|e: toml::de::Error| {
        if overrides.is_empty() {
            // Re-parse the text for an error with line and column.
            match text.map(|t| io::parse_toml::<SceneFile>(path, t)) {
                Some(Err(e2)) => e2,
                _ => FileError::toml(path, e),
            }
        } else {
            FileError::invalid(path, format!("after overrides: {e}"))
        }
    })?;
    let base = path.parent().unwrap_or(Path::new("."));
    Ok(sf.absolutize(base))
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

    pub(super) fn absolutize(mut self, base: &Path) -> Self {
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
}
