//! `[[resistance]]` (forest) and `[[dam]]` tables of a scene: their serde types, checks and
//! resolution (a drag coefficient per cell; walls burnt into the DEM).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{ConfigError, check_crs};
use crate::io::{self, FileError};
use granava_core::physics::resistance::C_RES_DEFAULT;
use granava_core::scene::{Dam, Resistance};
use granava_core::terrain::{Crest, Polyline, Raster, burn_dam, rasterize};

/// Highest dam accepted (m above the ground): more is a unit or attribute error.
pub const MAX_DAM_HEIGHT_M: f64 = 100.0;

/// A resistance area (forest): polygons where the flow feels a drag τ = ρ c_res |u|².
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResistanceCfg {
    /// Polygons: shapefile or GeoJSON.
    pub areas: PathBuf,
    /// Drag coefficient c_res (dimensionless); default 0.01, AvaFrame com1DFA's `cResH`.
    #[serde(default = "c_res_default")]
    pub c_res: f64,
    /// Slope-normal depth (m) above which a cell's forest is destroyed for the rest of the run
    /// (AvaFrame's `forestThMax` is 10 m). Default: never.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub destroy_depth_m: Option<f64>,
    /// Slope-parallel speed (m/s) above which it is destroyed (AvaFrame's `forestVMax` is
    /// 40 m/s). Default: never.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub destroy_speed_m_s: Option<f64>,
}

fn c_res_default() -> f64 {
    C_RES_DEFAULT
}

/// A dam: walls along lines, the crest from the lines' z (3-D lines) or a height above the
/// ground, flanks at a wall slope.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DamCfg {
    /// Lines: shapefile (PolylineZ for a crest from z) or GeoJSON ([x, y, z] positions).
    pub lines: PathBuf,
    /// Crest height above the ground under the line (m), for every line (overrides z and the
    /// attribute).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_m: Option<f64>,
    /// Numeric attribute of the lines holding their crest height above the ground (m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_attribute: Option<String>,
    /// Inclination of the wall's flanks from the horizontal (degrees, in (0, 90)).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slope_deg: Option<f64>,
    /// Numeric attribute holding the flank inclination (degrees); AvaFrame's is `slope`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slope_attribute: Option<String>,
}

/// The drag coefficient per cell of the `[[resistance]]` tables (a later table wins where
/// areas overlap); `None` without any.
pub(super) fn resistance(
    path: &Path,
    dem: &Raster<f64>,
    tables: &[ResistanceCfg],
) -> Result<Option<Resistance>, ConfigError> {
    if tables.is_empty() {
        return Ok(None);
    }
    let bad = |m: String| -> ConfigError { FileError::invalid(path, m).into() };
    let limit = |key: &str, f: fn(&ResistanceCfg) -> Option<f64>| -> Result<f64, ConfigError> {
        let vals: Vec<f64> = tables.iter().filter_map(f).collect();
        if let Some(v) = vals.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return Err(bad(format!("resistance.{key} must be positive, got {v}")));
        }
        if vals.windows(2).any(|w| w[0] != w[1]) {
            return Err(bad(format!(
                "resistance.{key} differs between the [[resistance]] tables ({vals:?}); give one value (it is the flow's, not the forest's)"
            )));
        }
        Ok(vals.first().copied().unwrap_or(f64::INFINITY))
    };
    let destroy_depth_m = limit("destroy_depth_m", |t| t.destroy_depth_m)?;
    let destroy_speed_m_s = limit("destroy_speed_m_s", |t| t.destroy_speed_m_s)?;
    let g = &dem.geom;
    let mut coefficient = vec![0.0; g.len()];
    let mut outline = Vec::new();
    for t in tables {
        let f = &t.areas;
        if !(t.c_res.is_finite() && t.c_res >= 0.0 && t.c_res <= 1.0) {
            return Err(bad(format!(
                "resistance.c_res of {} must be in [0, 1] (AvaFrame's cResH is 0.01), got {}",
                f.display(),
                t.c_res
            )));
        }
        let layer =
            io::read_polygons(f, None).map_err(|e| bad(format!("resistance.areas: {e}")))?;
        check_crs(path, dem, f, layer.crs_wkt.as_deref())?;
        for (k, p) in layer.polygons.iter().enumerate() {
            let area = p.area();
            if !(area.is_finite() && area > 0.0) {
                return Err(bad(format!(
                    "resistance.areas: polygon {k} of {} has no area; delete it or redraw it",
                    f.display()
                )));
            }
            let mask = rasterize(g, std::slice::from_ref(p));
            let mut cells = 0usize;
            for (c, m) in mask.iter().enumerate() {
                if *m && dem.data[c].is_finite() {
                    coefficient[c] = t.c_res;
                    cells += 1;
                }
            }
            if cells == 0 {
                return Err(bad(format!(
                    "resistance.areas: polygon {k} of {} ({area:.0} m²) contains no cell centre of the DEM's {} m cells; check its coordinates and CRS, or use smaller cells",
                    f.display(),
                    g.cell
                )));
            }
            outline.push(p.clone());
        }
    }
    Ok(Some(Resistance {
        coefficient,
        destroy_depth_m,
        destroy_speed_m_s,
        outline,
    }))
}

/// Burns the `[[dam]]` walls into the DEM, in order; returns each line with its volume.
pub(super) fn dams(
    path: &Path,
    dem: &mut Raster<f64>,
    tables: &[DamCfg],
) -> Result<Vec<Dam>, ConfigError> {
    let bad = |m: String| -> ConfigError { FileError::invalid(path, m).into() };
    let mut out = Vec::new();
    for t in tables {
        let f = &t.lines;
        let (height_attr, slope_attr) = dam_attributes(path, t)?;
        let attrs: Vec<&str> = height_attr
            .iter()
            .chain(slope_attr.iter())
            .copied()
            .collect();
        let layer = io::read_lines_z(f, &attrs).map_err(|e| bad(format!("dam.lines: {e}")))?;
        check_crs(path, dem, f, layer.crs_wkt.as_deref())?;
        for (n, line) in layer.lines.iter().enumerate() {
            let what = format!("dam.lines: feature {} of {}", layer.feature[n], f.display());
            check_on_terrain(path, &what, dem, line)?;
            let vals = &layer.values[n];
            let slope = match (t.slope_deg, slope_attr) {
                (Some(s), _) => s,
                (None, a) => {
                    let a = a.unwrap_or_default();
                    let s = vals[attrs.len() - 1].ok_or_else(|| {
                        bad(format!("{what} has no value for the slope attribute `{a}`"))
                    })?;
                    check_slope(path, &format!("{what}: attribute `{a}`"), s)?;
                    s
                }
            };
            let height = match (t.height_m, height_attr) {
                (Some(h), _) => Some(h),
                (None, Some(a)) => Some(attribute_height(path, &what, a, vals[0])?),
                (None, None) => None,
            };
            let volume_m3 = match (height, &layer.z[n]) {
                (Some(h), _) => burn_dam(dem, line, Crest::Height(h), slope),
                (None, Some(z)) => {
                    check_crest(path, &what, dem, line, z)?;
                    burn_dam(dem, line, Crest::Elevation(z), slope)
                }
                (None, None) => {
                    return Err(bad(format!(
                        "{what} is a 2-D line (no z values for the crest); give `height_m` or `height_attribute` (m above the ground), or a 3-D line (PolylineZ)"
                    )));
                }
            };
            out.push(Dam {
                line: line.clone(),
                volume_m3,
            });
        }
    }
    Ok(out)
}

/// A `[[dam]]` table's own checks, and the attributes its lines' height (unless `height_m`
/// gives it) and slope (unless `slope_deg` gives it) are read from.
fn dam_attributes<'a>(
    path: &Path,
    t: &'a DamCfg,
) -> Result<(Option<&'a str>, Option<&'a str>), ConfigError> {
    let f = &t.lines;
    if let Some(h) = t.height_m
        && !(h.is_finite() && h > 0.0 && h <= MAX_DAM_HEIGHT_M)
    {
        return Err(FileError::invalid(
            path,
            format!(
                "dam.height_m for {} must be in (0, {MAX_DAM_HEIGHT_M}] m above the ground, got {h}",
                f.display()
            ),
        )
        .into());
    }
    if let Some(s) = t.slope_deg {
        check_slope(path, &format!("dam.slope_deg for {}", f.display()), s)?;
    }
    let height_attr = if t.height_m.is_some() {
        None
    } else {
        t.height_attribute.as_deref()
    };
    let slope_attr = match (t.slope_deg, t.slope_attribute.as_deref()) {
        (Some(_), _) => None,
        (None, Some(a)) => Some(a),
        (None, None) => {
            return Err(FileError::invalid(
                path,
                format!(
                    "dam for {}: give the wall's inclination, `slope_deg` (degrees from the horizontal) or `slope_attribute` (AvaFrame's is \"slope\")",
                    f.display()
                ),
            )
            .into());
        }
    };
    Ok((height_attr, slope_attr))
}

/// Every vertex of a dam's line lies on a DEM cell with a value.
fn check_on_terrain(
    path: &Path,
    what: &str,
    dem: &Raster<f64>,
    line: &Polyline,
) -> Result<(), ConfigError> {
    let g = &dem.geom;
    for &(x, y) in &line.points {
        let msg = match g.cell_of(x, y) {
            None => format!(
                "{what}: the vertex ({x:.1}, {y:.1}) lies outside the DEM (x {:.1}..{:.1}, y {:.1}..{:.1}); check the line's coordinates and CRS",
                g.x_min,
                g.x_max(),
                g.y_min,
                g.y_max()
            ),
            Some((i, j)) if !dem.get(i, j).is_finite() => format!(
                "{what}: the vertex ({x:.1}, {y:.1}) lies on a NODATA cell of the DEM; move the line onto the terrain"
            ),
            Some(_) => continue,
        };
        return Err(FileError::invalid(path, msg).into());
    }
    Ok(())
}

/// A dam height read from the attribute `a` (value `v`), in (0, MAX_DAM_HEIGHT_M] m.
fn attribute_height(path: &Path, what: &str, a: &str, v: Option<f64>) -> Result<f64, ConfigError> {
    let bad = |m: String| -> ConfigError { FileError::invalid(path, m).into() };
    let h = v.ok_or_else(|| {
        bad(format!(
            "{what} has no value for the height attribute `{a}`"
        ))
    })?;
    if !(h.is_finite() && h > 0.0 && h <= MAX_DAM_HEIGHT_M) {
        return Err(bad(format!(
            "{what}: attribute `{a}` is {h} m; a dam height must be in (0, {MAX_DAM_HEIGHT_M}] m above the ground"
        )));
    }
    Ok(h)
}

/// A 3-D crest `z` (m a.s.l.) is somewhere above the ground and nowhere more than
/// MAX_DAM_HEIGHT_M above it: more is a wrong unit or vertical datum, none a file of heights.
fn check_crest(
    path: &Path,
    what: &str,
    dem: &Raster<f64>,
    line: &Polyline,
    z: &[f64],
) -> Result<(), ConfigError> {
    let bad = |m: String| -> ConfigError { FileError::invalid(path, m).into() };
    for (k, (&(x, y), zc)) in line.points.iter().zip(z).enumerate() {
        let ground = granava_core::terrain::bilinear(dem, x, y);
        if !zc.is_finite() || zc - ground > MAX_DAM_HEIGHT_M {
            return Err(bad(format!(
                "{what}: vertex {k} (counting from 0) has crest z = {zc} m over ground at {ground:.1} m, {:.1} m above it; a dam's crest must be at most {MAX_DAM_HEIGHT_M} m above the ground: check the z values' unit and vertical datum",
                zc - ground
            )));
        }
    }
    let above = line
        .points
        .iter()
        .zip(z)
        .any(|(&(x, y), zc)| *zc > granava_core::terrain::bilinear(dem, x, y));
    if !above {
        return Err(bad(format!(
            "{what}: the line's z values (the crest elevation, m a.s.l.) are nowhere above the ground; if they are heights, set `height_m` or `height_attribute` instead"
        )));
    }
    Ok(())
}

fn check_slope(path: &Path, what: &str, s: f64) -> Result<(), ConfigError> {
    if s.is_finite() && s > 0.0 && s < 90.0 {
        Ok(())
    } else {
        Err(FileError::invalid(
            path,
            format!(
                "{what} is {s}°; the wall's inclination from the horizontal must be in (0, 90) degrees"
            ),
        )
        .into())
    }
}
