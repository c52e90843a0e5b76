//! Polygon and line layers from shapefiles (`.shp` + `.dbf` + `.prj`) and GeoJSON.
//!
//! GeoJSON is walked as plain JSON rather than through a typed model, so that every problem can
//! be reported with the feature index and the fix. Rings are returned unclosed (the closing
//! duplicate point is dropped); multi-part shapes become one [`Polygon`]/[`Polyline`] per part.

mod geojson;
mod shp;

pub use geojson::{write_features_geojson, write_polygons_geojson};

use super::{IoError, ext_lower};
use granava_core::terrain::{Polygon, Polyline};
use std::path::Path;

/// A ring of vertices and whether it is an outer boundary (else a hole).
type TaggedRing = (bool, Vec<(f64, f64)>);

/// Polygons of a layer with, per polygon, the requested numeric attribute.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VectorLayer {
    pub polygons: Vec<Polygon>,
    /// Same length as `polygons`; all `None` when no attribute was asked for, and `None` where a
    /// feature's value is empty (null), so the caller can apply its default.
    pub values: Vec<Option<f64>>,
    pub crs_wkt: Option<String>,
}

/// Lines of a layer with the z of their vertices where the file has them, and per line the
/// requested numeric attributes (dams: a 3-D line's z is the crest elevation).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LineLayer {
    /// One per part of each feature.
    pub lines: Vec<Polyline>,
    /// Per line, the z (m) of each of its points, when the file stores z (shapefile
    /// PolylineZ, GeoJSON positions [x, y, z] throughout the line).
    pub z: Vec<Option<Vec<f64>>>,
    /// Per line, one value per requested attribute (`None` where the feature's value is empty).
    pub values: Vec<Vec<Option<f64>>>,
    /// Per line, the index of its feature (counting from 0), for messages.
    pub feature: Vec<usize>,
    pub crs_wkt: Option<String>,
}

const POLY_EXT_HELP: &str =
    "give polygons as .shp (with its .shx, .dbf and .prj beside it) or .geojson";
const LINE_EXT_HELP: &str = "give lines as .shp (with its .shx and .prj beside it) or .geojson";

fn geom_err(path: &Path, msg: String) -> IoError {
    IoError::Geometry {
        path: path.to_path_buf(),
        msg,
    }
}

fn shp_err(path: &Path, e: shapefile::Error) -> IoError {
    match e {
        // The reader asks for the bytes its headers promise: a short read is a truncated file.
        shapefile::Error::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            IoError::Truncated {
                path: path.to_path_buf(),
                msg: "the shapefile ends inside a record its header announces".into(),
            }
        }
        shapefile::Error::IoError(io) => IoError::from_io(path, "read the shapefile", io),
        e => IoError::Shapefile {
            path: path.to_path_buf(),
            msg: format!("{e}; the file is damaged or not a shapefile, re-export it from the GIS"),
        },
    }
}

fn check_exists(path: &Path) -> Result<(), IoError> {
    if path.exists() {
        Ok(())
    } else {
        Err(IoError::NotFound {
            path: path.to_path_buf(),
        })
    }
}

/// What a reader takes from a layer's geometries: the same loop over features reads both.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Polygons,
    Lines,
}

impl Kind {
    /// The geometry, in the plural and the singular, for messages.
    fn names(self) -> (&'static str, &'static str) {
        match self {
            Kind::Polygons => ("polygons", "polygon"),
            Kind::Lines => ("lines", "line"),
        }
    }

    /// Which files hold it.
    fn help(self) -> &'static str {
        match self {
            Kind::Polygons => POLY_EXT_HELP,
            Kind::Lines => LINE_EXT_HELP,
        }
    }
}

/// One part of a feature's geometry as the file has it: a polygon's rings, tagged outer or
/// hole, or a line's vertices with their z where given.
enum Part {
    Rings(Vec<TaggedRing>),
    Line(Vec<Vertex>),
}

/// A layer read by [`read_layer`]: what `build` made of each part with its feature's index,
/// each feature's numeric attributes and text label, and the CRS.
struct Layer<T> {
    items: Vec<(usize, T)>,
    values: Vec<Vec<Option<f64>>>,
    /// Empty unless a label attribute was asked for.
    labels: Vec<Option<String>>,
    crs_wkt: Option<String>,
}

/// The one feature loop of every reader: a shapefile's shapes or a GeoJSON's features in
/// file order, each checked to hold `kind` (a null geometry refused), its parts handed to
/// `build` (feature index, part) as they come, the numeric `attributes` of each feature and
/// its `label` attribute as text (a shapefile's from its `.dbf`, read only when asked for). A
/// layer without features or without any part is refused.
fn read_layer<T>(
    path: &Path,
    kind: Kind,
    attributes: &[&str],
    label: Option<&str>,
    mut build: impl FnMut(usize, Part) -> Result<Vec<T>, IoError>,
) -> Result<Layer<T>, IoError> {
    check_exists(path)?;
    let layer = match ext_lower(path).as_str() {
        "shp" => shp::layer(path, kind, attributes, label, &mut build)?,
        "geojson" | "json" => geojson::layer(path, kind, attributes, label, &mut build)?,
        ext => {
            return Err(IoError::UnsupportedExtension {
                path: path.to_path_buf(),
                ext: ext.to_string(),
                expected: kind.help(),
            });
        }
    };
    if layer.items.is_empty() {
        let (plural, one) = kind.names();
        return Err(geom_err(
            path,
            format!("the layer's features hold no {plural}; draw at least one {one}"),
        ));
    }
    Ok(layer)
}

/// The error of a layer without features.
fn no_features(path: &Path, kind: Kind) -> IoError {
    geom_err(
        path,
        format!(
            "the layer has no features; draw at least one {}",
            kind.names().1
        ),
    )
}

/// A line part's vertices; a polygon's rings where lines are expected cannot come from the
/// feature loop, which checks the kind first.
fn line_part(path: &Path, k: usize, part: Part) -> Result<Vec<Vertex>, IoError> {
    match part {
        Part::Line(v) => Ok(v),
        Part::Rings(_) => Err(wrong_type(path, k, "polygon", "lines")),
    }
}

/// Reads polygons and, if `attribute` is given, that numeric field of each feature.
pub fn read_polygons(path: &Path, attribute: Option<&str>) -> Result<VectorLayer, IoError> {
    let attrs: Vec<&str> = attribute.into_iter().collect();
    let layer = read_layer(path, Kind::Polygons, &attrs, None, |k, part| match part {
        Part::Rings(rings) => assemble(path, k, rings),
        Part::Line(_) => Err(wrong_type(path, k, "line", "polygons")),
    })?;
    let (polygons, values) = layer
        .items
        .into_iter()
        .map(|(k, p)| (p, layer.values[k].first().copied().flatten()))
        .unzip();
    Ok(VectorLayer {
        polygons,
        values,
        crs_wkt: layer.crs_wkt,
    })
}

/// Reads polylines (multi-part lines give one polyline per part) and the layer's CRS.
pub fn read_lines(path: &Path) -> Result<(Vec<Polyline>, Option<String>), IoError> {
    let layer = read_layer(path, Kind::Lines, &[], None, |k, part| {
        let v = line_part(path, k, part)?;
        Ok(vec![check_line(
            path,
            k,
            v.iter().map(|p| (p.0, p.1)).collect(),
        )?])
    })?;
    Ok((
        layer.items.into_iter().map(|(_, l)| l).collect(),
        layer.crs_wkt,
    ))
}

/// Reads lines with their z and the numeric `attributes` of their features.
pub fn read_lines_z(path: &Path, attributes: &[&str]) -> Result<LineLayer, IoError> {
    let layer = read_layer(path, Kind::Lines, attributes, None, |k, part| {
        Ok(vec![check_line_z(path, k, line_part(path, k, part)?)?])
    })?;
    let mut out = LineLayer {
        crs_wkt: layer.crs_wkt,
        ..Default::default()
    };
    for (k, (line, z)) in layer.items {
        out.lines.push(line);
        out.z.push(z);
        out.values.push(layer.values[k].clone());
        out.feature.push(k);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Geometry checks shared by both formats

/// A vertex with its z where the file has one.
type Vertex = (f64, f64, Option<f64>);

/// [`check_line`] for vertices with z: finite coordinates, repeated points dropped (keeping the
/// first's z), at least two points; z is kept only when every vertex has one.
fn check_line_z(
    path: &Path,
    feature: usize,
    pts: Vec<Vertex>,
) -> Result<(Polyline, Option<Vec<f64>>), IoError> {
    if let Some(&(x, y, z)) = pts
        .iter()
        .find(|(x, y, z)| !(x.is_finite() && y.is_finite() && z.is_none_or(f64::is_finite)))
    {
        return Err(geom_err(
            path,
            format!(
                "feature {feature} (counting from 0) has a non-finite coordinate ({x}, {y}, {}); fix its vertices",
                z.map_or("-".into(), |z| z.to_string())
            ),
        ));
    }
    let mut v: Vec<Vertex> = Vec::with_capacity(pts.len());
    for p in pts {
        if v.last().is_none_or(|q| (q.0, q.1) != (p.0, p.1)) {
            v.push(p);
        }
    }
    if v.len() < 2 {
        return Err(geom_err(
            path,
            format!(
                "feature {feature} (counting from 0) is a line with fewer than 2 distinct points; delete it or redraw it"
            ),
        ));
    }
    let z = v.iter().map(|p| p.2).collect::<Option<Vec<f64>>>();
    let line = Polyline {
        points: v.iter().map(|p| (p.0, p.1)).collect(),
    };
    Ok((line, z))
}

/// Drops the closing duplicate point and checks coordinates are finite.
fn clean_ring(
    path: &Path,
    feature: usize,
    mut pts: Vec<(f64, f64)>,
) -> Result<Vec<(f64, f64)>, IoError> {
    if let Some(&(x, y)) = pts.iter().find(|(x, y)| !(x.is_finite() && y.is_finite())) {
        return Err(geom_err(
            path,
            format!(
                "feature {feature} (counting from 0) has a non-finite coordinate ({x}, {y}); fix its vertices"
            ),
        ));
    }
    if pts.len() > 1 && pts.first() == pts.last() {
        pts.pop();
    }
    Ok(pts)
}

fn ring_area(r: &[(f64, f64)]) -> f64 {
    Polygon {
        rings: vec![r.to_vec()],
    }
    .area()
}

/// Builds polygons from rings tagged outer/inner: each inner ring goes to the outer ring that
/// contains it (an inner ring inside none is taken as an outer ring, which forgives files with
/// reversed ring orientation). Empty or degenerate rings are refused.
fn assemble(path: &Path, feature: usize, rings: Vec<TaggedRing>) -> Result<Vec<Polygon>, IoError> {
    let mut polys: Vec<Polygon> = Vec::new();
    let mut holes = Vec::new();
    for (outer, pts) in rings {
        let pts = clean_ring(path, feature, pts)?;
        if pts.len() < 3 || ring_area(&pts) <= 0.0 {
            return Err(geom_err(
                path,
                format!(
                    "feature {feature} (counting from 0) has an empty or degenerate ring ({} distinct points, zero area); delete the feature or redraw it with at least 3 vertices",
                    pts.len()
                ),
            ));
        }
        if outer {
            polys.push(Polygon { rings: vec![pts] });
        } else {
            holes.push(pts);
        }
    }
    for h in holes {
        let (x, y) = h[0];
        match polys.iter_mut().find(|p| {
            Polygon {
                rings: vec![p.rings[0].clone()],
            }
            .contains(x, y)
        }) {
            Some(p) => p.rings.push(h),
            None => polys.push(Polygon { rings: vec![h] }),
        }
    }
    if polys.is_empty() {
        return Err(geom_err(
            path,
            format!(
                "feature {feature} (counting from 0) has an empty polygon; delete the feature or draw its outline"
            ),
        ));
    }
    Ok(polys)
}

fn check_line(path: &Path, feature: usize, pts: Vec<(f64, f64)>) -> Result<Polyline, IoError> {
    let mut pts = clean_ring(path, feature, pts)?;
    pts.dedup();
    if pts.len() < 2 {
        return Err(geom_err(
            path,
            format!(
                "feature {feature} (counting from 0) is a line with fewer than 2 distinct points; delete it or redraw it"
            ),
        ));
    }
    Ok(Polyline { points: pts })
}

fn wrong_type(path: &Path, feature: usize, found: &str, wanted: &str) -> IoError {
    geom_err(
        path,
        format!(
            "feature {feature} (counting from 0) is a {found}, but {wanted} are expected here; give a layer of {wanted}"
        ),
    )
}

/// The attribute `attribute` of each polygon of the layer as text (numbers as written by
/// Rust's `{}`), in the order of [`read_polygons`] (each part of a multi-part feature takes its
/// feature's value); `None` where the value is empty or null.
pub fn read_polygon_labels(path: &Path, attribute: &str) -> Result<Vec<Option<String>>, IoError> {
    let layer = read_layer(
        path,
        Kind::Polygons,
        &[],
        Some(attribute),
        |k, part| match part {
            Part::Rings(rings) => assemble(path, k, rings),
            Part::Line(_) => Err(wrong_type(path, k, "line", "polygons")),
        },
    )?;
    Ok(layer
        .items
        .iter()
        .map(|(k, _)| layer.labels[*k].clone())
        .collect())
}

fn list(names: &[String]) -> String {
    if names.is_empty() {
        "(none)".into()
    } else {
        names
            .iter()
            .map(|n| format!("`{n}`"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::crs;

    #[test]
    fn geojson_round_trip_with_crs() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out/polys.geojson");
        let poly = Polygon {
            rings: vec![
                vec![(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)],
                vec![(2.0, 2.0), (2.0, 4.0), (4.0, 4.0), (4.0, 2.0)],
            ],
        };
        let wkt = crs::wkt_for_epsg(31287);
        write_polygons_geojson(&p, std::slice::from_ref(&poly), Some(&wkt)).unwrap();
        let layer = read_polygons(&p, None).unwrap();
        assert_eq!(layer.polygons, vec![poly]);
        assert_eq!(layer.values, vec![None]);
        assert_eq!(layer.crs_wkt.as_deref(), Some(wkt.as_str()));
    }

    #[test]
    fn reversed_shapefile_rings_are_forgiven() {
        let ring = vec![(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)];
        let polys = assemble(Path::new("x.shp"), 0, vec![(false, ring.clone())]).unwrap();
        assert_eq!(polys, vec![Polygon { rings: vec![ring] }]);
    }
}
