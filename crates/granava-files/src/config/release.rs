//! What a scene releases: its release scenarios, the release polygons or raster and their
//! thickness, secondary release areas and the inflow hydrograph, each burnt onto the DEM.

use super::scene_file::SceneFile;
use super::{ConfigError, check_crs, finite_points};
use crate::io;
use crate::io::FileError;
use granava_core::scene::{Inflow, SecondaryRelease};
use granava_core::terrain::{Polygon, Raster, rasterize};
use std::path::{Path, PathBuf};

/// Largest release or erodible thickness accepted (m, slope-normal): ten times the deepest
/// release of record; more is a unit or attribute error.
pub const MAX_THICKNESS_M: f64 = 100.0;

/// The release depth (slope-normal, m) per cell, the release outlines, and the warnings.
pub(super) type ReleaseArrays = (Vec<f64>, Vec<Polygon>, Vec<String>);

/// The scene's parts that its release sections build (`SceneFile::released`).
pub(super) struct Released {
    pub(super) depth: Vec<f64>,
    pub(super) outline: Vec<Polygon>,
    pub(super) warnings: Vec<String>,
    pub(super) inflow: Option<Inflow>,
    pub(super) secondary: Vec<SecondaryRelease>,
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
pub(super) fn thickness_raster(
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
pub(super) fn burn_release(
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

/// Warnings about release polygons that are accepted but probably not meant: a ring that
/// crosses itself (its inside is then the even–odd rule's, not what was drawn) and a zero
/// thickness (nothing is released there).
pub(super) fn release_warnings(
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

/// How the polygons of a release layer (`release.areas`, `secondary_release.areas`) get their
/// slope-normal thickness: the one decision both make.
pub(super) enum Thickness<'a> {
    /// `thickness_m`: one thickness for every polygon, over any attribute.
    Fixed(f64),
    /// `thickness_attribute`: each polygon's own value of it.
    Attribute(&'a str),
    /// Thickness 1: the polygons mask a `thickness_raster`.
    Mask,
}

impl<'a> Thickness<'a> {
    /// A fixed thickness if given, else the attribute; neither is refused naming `key` and
    /// `ways`, the keys that would give one.
    fn of_layer(
        path: &Path,
        key: &str,
        fixed: Option<f64>,
        attribute: Option<&'a str>,
        ways: &str,
    ) -> Result<Self, ConfigError> {
        match (fixed, attribute) {
            (Some(t), _) => Ok(Self::Fixed(t)),
            (None, Some(a)) => Ok(Self::Attribute(a)),
            (None, None) => {
                Err(FileError::invalid(path, format!("{key}: set {ways} for the areas")).into())
            }
        }
    }

    /// The attribute to read with the layer, if the thickness comes from one.
    fn attribute(&self) -> Option<&'a str> {
        match self {
            Self::Attribute(a) => Some(a),
            _ => None,
        }
    }

    /// The thickness of polygon `k` of `file`, whose attribute values are `values`.
    fn of_polygon(
        &self,
        path: &Path,
        key: &str,
        file: &Path,
        k: usize,
        values: &[Option<f64>],
    ) -> Result<f64, ConfigError> {
        match self {
            Self::Fixed(t) => Ok(*t),
            Self::Mask => Ok(1.0),
            Self::Attribute(_) => values.get(k).copied().flatten().ok_or_else(|| {
                FileError::invalid(
                    path,
                    format!(
                        "{key}: polygon {k} of {} has no value for the thickness attribute",
                        file.display()
                    ),
                )
                .into()
            }),
        }
    }
}

impl SceneFile {
    /// What the release and secondary-release sections build on the DEM (dams burnt in):
    /// the release depth and outline, the inflow, the secondary areas; refused when nothing
    /// is released.
    pub(super) fn released(&self, path: &Path, dem: &Raster<f64>) -> Result<Released, ConfigError> {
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
        let out = match &r.scenario_attribute {
            Some(attr) => scenarios_by_attribute(path, files, attr)?,
            None => scenarios_by_file(path, files)?,
        };
        check_scenario_folders(path, &out)?;
        Ok(out)
    }

    /// The scenario this scene releases: the one `release.scenario` names, or the only one.
    pub(super) fn chosen_scenario(&self, path: &Path) -> Result<Scenario, ConfigError> {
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
    pub(super) fn release(
        &self,
        path: &Path,
        dem: &Raster<f64>,
    ) -> Result<ReleaseArrays, ConfigError> {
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
    pub(super) fn release_polygons(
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
            let thickness = if masked {
                Thickness::Mask
            } else {
                Thickness::of_layer(
                    path,
                    "release",
                    r.thickness_m,
                    r.thickness_attribute.as_deref(),
                    "`thickness_m`, `thickness_attribute` or `thickness_raster`",
                )?
            };
            let layer = io::read_polygons(areas, thickness.attribute())?;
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
                let th = thickness.of_polygon(path, "release", areas, k, &layer.values)?;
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
    pub(super) fn secondary(
        &self,
        path: &Path,
        dem: &Raster<f64>,
        primary: &[f64],
    ) -> Result<Vec<SecondaryRelease>, ConfigError> {
        let Some(s) = &self.secondary_release else {
            return Ok(Vec::new());
        };
        let key = "secondary_release";
        let thickness = Thickness::of_layer(
            path,
            key,
            s.thickness_m,
            s.thickness_attribute.as_deref(),
            "`thickness_m` or `thickness_attribute`",
        )?;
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
        let layer = io::read_polygons(&s.areas, thickness.attribute())?;
        check_crs(path, dem, &s.areas, layer.crs_wkt.as_deref())?;
        let file = s.areas.display();
        let mut owner: Vec<Option<usize>> = vec![None; dem.geom.len()];
        let mut out = Vec::new();
        for (k, p) in layer.polygons.into_iter().enumerate() {
            let th = thickness.of_polygon(path, key, &s.areas, k, &layer.values)?;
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
}

/// One scenario per value of `attr` in the one file of `release.areas`, in first-seen order.
fn scenarios_by_attribute(
    path: &Path,
    files: &[PathBuf],
    attr: &str,
) -> Result<Vec<Scenario>, ConfigError> {
    let mut out: Vec<Scenario> = Vec::new();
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
    Ok(out)
}

/// One scenario per file of `release.areas`, named by its stem.
fn scenarios_by_file(path: &Path, files: &[PathBuf]) -> Result<Vec<Scenario>, ConfigError> {
    let mut out: Vec<Scenario> = Vec::new();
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
    Ok(out)
}

/// Every scenario runs into a folder of its own name: one a folder can take, not the name of
/// a file the scenarios run writes beside them, and no two alike.
fn check_scenario_folders(path: &Path, out: &[Scenario]) -> Result<(), ConfigError> {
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
    Ok(())
}
