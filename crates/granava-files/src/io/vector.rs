//! Polygon and line layers from shapefiles (`.shp` + `.dbf` + `.prj`) and GeoJSON.
//!
//! GeoJSON is walked as plain JSON rather than through a typed model, so that every problem can
//! be reported with the feature index and the fix. Rings are returned unclosed (the closing
//! duplicate point is dropped); multi-part shapes become one [`Polygon`]/[`Polyline`] per part.

use super::{IoError, crs, ext_lower, read_prj, read_text, write_with_atomic};
use granava_core::terrain::{Polygon, Polyline};
use serde_json::{Map, Value, json};
use shapefile::record::polygon::GenericPolygon;
use shapefile::record::traits::HasXY;
use shapefile::{Shape, ShapeReader};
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

/// Reads polygons and, if `attribute` is given, that numeric field of each feature.
pub fn read_polygons(path: &Path, attribute: Option<&str>) -> Result<VectorLayer, IoError> {
    check_exists(path)?;
    match ext_lower(path).as_str() {
        "shp" => read_shp_polygons(path, attribute),
        "geojson" | "json" => read_geojson_polygons(path, attribute),
        ext => Err(IoError::UnsupportedExtension {
            path: path.to_path_buf(),
            ext: ext.to_string(),
            expected: POLY_EXT_HELP,
        }),
    }
}

/// Reads polylines (multi-part lines give one polyline per part) and the layer's CRS.
pub fn read_lines(path: &Path) -> Result<(Vec<Polyline>, Option<String>), IoError> {
    check_exists(path)?;
    match ext_lower(path).as_str() {
        "shp" => read_shp_lines(path),
        "geojson" | "json" => read_geojson_lines(path),
        ext => Err(IoError::UnsupportedExtension {
            path: path.to_path_buf(),
            ext: ext.to_string(),
            expected: LINE_EXT_HELP,
        }),
    }
}

// ---------------------------------------------------------------------------------------------
// Geometry checks shared by both formats

/// Reads lines with their z and the numeric `attributes` of their features.
pub fn read_lines_z(path: &Path, attributes: &[&str]) -> Result<LineLayer, IoError> {
    check_exists(path)?;
    match ext_lower(path).as_str() {
        "shp" => read_shp_lines_z(path, attributes),
        "geojson" | "json" => read_geojson_lines_z(path, attributes),
        ext => Err(IoError::UnsupportedExtension {
            path: path.to_path_buf(),
            ext: ext.to_string(),
            expected: LINE_EXT_HELP,
        }),
    }
}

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

fn read_shp_lines_z(path: &Path, attributes: &[&str]) -> Result<LineLayer, IoError> {
    let shapes = read_shapes(path)?;
    let mut per_feature: Vec<Vec<Vec<Vertex>>> = Vec::with_capacity(shapes.len());
    for (k, s) in shapes.iter().enumerate() {
        let xy_only = |p: &[(f64, f64)]| p.iter().map(|&(x, y)| (x, y, None)).collect();
        per_feature.push(match s {
            Shape::Polyline(l) => l.parts().iter().map(|p| xy_only(&xy(p))).collect(),
            Shape::PolylineM(l) => l.parts().iter().map(|p| xy_only(&xy(p))).collect(),
            Shape::PolylineZ(l) => l
                .parts()
                .iter()
                .map(|p| p.iter().map(|q| (q.x, q.y, Some(q.z))).collect())
                .collect(),
            Shape::NullShape => {
                return Err(geom_err(
                    path,
                    format!(
                        "feature {k} (counting from 0) has no geometry (null shape); delete it or draw its line"
                    ),
                ));
            }
            other => return Err(wrong_type(path, k, &shape_name(other), "lines")),
        });
    }
    if per_feature.is_empty() {
        return Err(geom_err(
            path,
            "the layer has no features; draw at least one line".into(),
        ));
    }
    let cols = attributes
        .iter()
        .map(|a| dbf_values(path, a, per_feature.len()))
        .collect::<Result<Vec<_>, _>>()?;
    let mut layer = LineLayer {
        crs_wkt: read_prj(&path.with_extension("prj"))?,
        ..Default::default()
    };
    for (k, parts) in per_feature.into_iter().enumerate() {
        for p in parts {
            let (l, z) = check_line_z(path, k, p)?;
            layer.lines.push(l);
            layer.z.push(z);
            layer.values.push(cols.iter().map(|c| c[k]).collect());
            layer.feature.push(k);
        }
    }
    Ok(layer)
}

fn read_geojson_lines_z(path: &Path, attributes: &[&str]) -> Result<LineLayer, IoError> {
    let root = parse_json(path)?;
    let feats = features(path, &root)?;
    if feats.is_empty() {
        return Err(geom_err(
            path,
            "the layer has no features; draw at least one line".into(),
        ));
    }
    let mut layer = LineLayer {
        crs_wkt: geojson_crs(&root),
        ..Default::default()
    };
    for (k, (g, props)) in feats.into_iter().enumerate() {
        let Some(g) = g else {
            return Err(geom_err(
                path,
                format!(
                    "feature {k} (counting from 0) has no geometry (null); delete it or draw its line"
                ),
            ));
        };
        let values = attributes
            .iter()
            .map(|a| property_value(path, k, props, a))
            .collect::<Result<Vec<_>, _>>()?;
        let mut parts = Vec::new();
        geometry_lines_z(path, k, g, &mut parts)?;
        for p in parts {
            let (l, z) = check_line_z(path, k, p)?;
            layer.lines.push(l);
            layer.z.push(z);
            layer.values.push(values.clone());
            layer.feature.push(k);
        }
    }
    Ok(layer)
}

/// The positions of a GeoJSON line with their third coordinate where given.
fn positions_z(path: &Path, k: usize, v: &Value) -> Result<Vec<Vertex>, IoError> {
    let Some(a) = v.as_array() else {
        return Err(geom_err(
            path,
            format!("feature {k} (counting from 0): expected an array of positions, found {v}"),
        ));
    };
    a.iter()
        .map(|p| {
            let (x, y) = position(path, k, p)?;
            let z = p.as_array().and_then(|c| c.get(2)).and_then(Value::as_f64);
            Ok((x, y, z))
        })
        .collect()
}

fn geometry_lines_z(
    path: &Path,
    k: usize,
    g: &Value,
    out: &mut Vec<Vec<Vertex>>,
) -> Result<(), IoError> {
    let ty = g.get("type").and_then(Value::as_str).unwrap_or("(none)");
    let coords = g.get("coordinates");
    match ty {
        "LineString" => out.push(positions_z(path, k, coords.unwrap_or(&Value::Null))?),
        "MultiLineString" => {
            for l in array(path, k, coords, "MultiLineString")? {
                out.push(positions_z(path, k, l)?);
            }
        }
        "GeometryCollection" => {
            for sub in array(path, k, g.get("geometries"), "GeometryCollection")? {
                geometry_lines_z(path, k, sub, out)?;
            }
        }
        other => return Err(wrong_type(path, k, other, "lines")),
    }
    Ok(())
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

// ---------------------------------------------------------------------------------------------
// Shapefile

fn xy<P: HasXY>(pts: &[P]) -> Vec<(f64, f64)> {
    pts.iter().map(|p| (p.x(), p.y())).collect()
}

fn poly_rings<P: HasXY>(p: &GenericPolygon<P>) -> Vec<TaggedRing> {
    p.rings()
        .iter()
        .map(|r| {
            (
                matches!(r, shapefile::PolygonRing::Outer(_)),
                xy(r.points()),
            )
        })
        .collect()
}

fn shape_name(s: &Shape) -> String {
    format!("{}", s.shapetype())
}

/// Checks the record structure of a `.shp` (and the length its `.shx` declares) against the
/// files' sizes before the shapefile reader trusts any count in them: a damaged count would
/// otherwise make it reserve gigabytes for points the file does not hold.
fn check_shp_structure(path: &Path) -> Result<(), IoError> {
    let trunc = |msg: String| IoError::Truncated {
        path: path.to_path_buf(),
        msg,
    };
    let bytes = std::fs::read(path).map_err(|e| IoError::from_io(path, "read the shapefile", e))?;
    let be = |at: usize| i32::from_be_bytes(bytes[at..at + 4].try_into().expect("4 bytes")) as i64;
    let le = |at: usize| i32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes")) as i64;
    if bytes.len() < 100 {
        return Err(trunc(format!(
            "{} bytes, shorter than the 100-byte header",
            bytes.len()
        )));
    }
    let declared = be(24) * 2;
    if declared > bytes.len() as i64 {
        return Err(trunc(format!(
            "its header declares {declared} bytes, the file has {}",
            bytes.len()
        )));
    }
    let mut at = 100usize;
    let mut k = 0usize;
    while at < bytes.len() {
        if at + 12 > bytes.len() {
            return Err(trunc(format!(
                "record {k} (counting from 0) is cut off in its header"
            )));
        }
        let content = be(at + 4) * 2;
        let end = at as i64 + 8 + content;
        if content < 4 || end > bytes.len() as i64 {
            return Err(trunc(format!(
                "record {k} (counting from 0) declares {content} bytes, beyond the end of the file"
            )));
        }
        let body = at + 8;
        // Bytes the record's counts need: polylines and polygons (also M, Z) list parts and
        // points after a 44-byte head; multipoints their points after a 40-byte head.
        let need = match le(body) {
            3 | 5 | 13 | 15 | 23 | 25 if content >= 44 => {
                let (parts, points) = (le(body + 36), le(body + 40));
                (parts >= 0 && points >= 0).then(|| 44 + 4 * parts + 16 * points)
            }
            8 | 18 | 28 if content >= 40 => {
                let points = le(body + 36);
                (points >= 0).then(|| 40 + 16 * points)
            }
            _ => Some(0),
        };
        if need.is_none_or(|n| n > content) {
            return Err(IoError::Shapefile {
                path: path.to_path_buf(),
                msg: format!(
                    "record {k} (counting from 0) declares more parts or points than its {content} bytes hold; the file is damaged, re-export it from the GIS"
                ),
            });
        }
        // A part's size is the difference of two indices the reader trusts: the first must be
        // 0 and each at most the next (the last at most the point count), or a damaged index
        // would make it reserve gigabytes.
        if content >= 44 && matches!(le(body), 3 | 5 | 13 | 15 | 23 | 25) {
            let (parts, points) = (le(body + 36) as usize, le(body + 40));
            let index = |i: usize| le(body + 44 + 4 * i);
            let ordered = (0..parts).all(|i| {
                let next = if i + 1 < parts { index(i + 1) } else { points };
                index(i) <= next && (i > 0 || index(0) == 0)
            });
            if !ordered {
                return Err(IoError::Shapefile {
                    path: path.to_path_buf(),
                    msg: format!(
                        "record {k} (counting from 0) has part indices that do not start at 0 and rise to its {points} points; the file is damaged, re-export it from the GIS"
                    ),
                });
            }
        }
        at = end as usize;
        k += 1;
    }
    let shx = path.with_extension("shx");
    if let Ok(ix) = std::fs::read(&shx) {
        let declared = if ix.len() >= 28 {
            i32::from_be_bytes(ix[24..28].try_into().expect("4 bytes")) as i64 * 2
        } else {
            i64::MAX
        };
        if declared > ix.len() as i64 || declared < 100 {
            return Err(IoError::Truncated {
                path: shx,
                msg: format!(
                    "the index declares {} bytes, the file has {}",
                    if declared == i64::MAX { 0 } else { declared },
                    ix.len()
                ),
            });
        }
    }
    Ok(())
}

fn read_shapes(path: &Path) -> Result<Vec<Shape>, IoError> {
    check_exists(path)?;
    check_shp_structure(path)?;
    let reader = ShapeReader::from_path(path).map_err(|e| shp_err(path, e))?;
    reader.read().map_err(|e| shp_err(path, e))
}

fn read_shp_polygons(path: &Path, attribute: Option<&str>) -> Result<VectorLayer, IoError> {
    let shapes = read_shapes(path)?;
    let mut per_feature = Vec::with_capacity(shapes.len());
    for (k, s) in shapes.iter().enumerate() {
        let rings = match s {
            Shape::Polygon(p) => poly_rings(p),
            Shape::PolygonM(p) => poly_rings(p),
            Shape::PolygonZ(p) => poly_rings(p),
            Shape::NullShape => {
                return Err(geom_err(
                    path,
                    format!(
                        "feature {k} (counting from 0) has no geometry (null shape); delete it or draw its polygon"
                    ),
                ));
            }
            other => return Err(wrong_type(path, k, &shape_name(other), "polygons")),
        };
        per_feature.push(assemble(path, k, rings)?);
    }
    if per_feature.is_empty() {
        return Err(geom_err(
            path,
            "the layer has no features; draw at least one polygon".into(),
        ));
    }
    let values = match attribute {
        None => vec![None; per_feature.len()],
        Some(attr) => dbf_values(path, attr, per_feature.len())?,
    };
    let mut layer = VectorLayer {
        crs_wkt: read_prj(&path.with_extension("prj"))?,
        ..Default::default()
    };
    for (polys, v) in per_feature.into_iter().zip(values) {
        for p in polys {
            layer.polygons.push(p);
            layer.values.push(v);
        }
    }
    Ok(layer)
}

/// The records of the `.dbf` beside `path` (one per shape, `n` of them), the name of its field
/// `attr` (matched exactly, else ignoring case) and every field's name; errors name the file
/// and the fix.
fn dbf_records(
    path: &Path,
    attr: &str,
    n: usize,
) -> Result<(Vec<shapefile::dbase::Record>, String, Vec<String>), IoError> {
    use shapefile::dbase;
    let dbf = path.with_extension("dbf");
    if !dbf.exists() {
        return Err(IoError::Shapefile {
            path: path.to_path_buf(),
            msg: format!(
                "attribute `{attr}` is asked for but the attribute table {} is missing; copy the .dbf beside the .shp",
                dbf.display()
            ),
        });
    }
    // dbase's own text of a header error is Rust Debug output (`Error { kind: … }`): a short
    // read is a truncated file, anything else is told by its kind.
    let dbf_err = |e: dbase::Error| match e.kind() {
        dbase::ErrorKind::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            IoError::Truncated {
                path: dbf.clone(),
                msg: "the attribute table ends before the fields and records its header announces"
                    .into(),
            }
        }
        kind => IoError::Shapefile {
            path: dbf.clone(),
            msg: format!("cannot read the attribute table: {kind}; re-export the layer"),
        },
    };
    let mut reader = dbase::Reader::from_path(&dbf).map_err(dbf_err)?;
    let names: Vec<String> = reader
        .fields()
        .iter()
        .map(|f| f.name().to_string())
        .collect();
    let Some(field) = names
        .iter()
        .find(|n| *n == attr)
        .or_else(|| names.iter().find(|n| n.eq_ignore_ascii_case(attr)))
        .cloned()
    else {
        return Err(IoError::MissingAttribute {
            path: path.to_path_buf(),
            feature: 0,
            attribute: attr.to_string(),
            available: list(&names),
        });
    };
    let records = reader.read().map_err(dbf_err)?;
    if records.len() != n {
        return Err(IoError::Shapefile {
            path: dbf.clone(),
            msg: format!(
                "the attribute table has {} records for {n} shapes; the .shp and .dbf do not belong together, re-export the layer",
                records.len()
            ),
        });
    }
    Ok((records, field, names))
}

/// The numeric field `attr` of every record of the `.dbf` beside `path`.
fn dbf_values(path: &Path, attr: &str, n: usize) -> Result<Vec<Option<f64>>, IoError> {
    use shapefile::dbase::FieldValue;
    let (records, field, names) = dbf_records(path, attr, n)?;
    records
        .iter()
        .enumerate()
        .map(|(k, rec)| {
            let bad = |shown: String| {
                geom_err(
                    path,
                    format!("attribute `{field}` of feature {k} (counting from 0) is {shown}, not a number; enter a number"),
                )
            };
            match rec.get(&field) {
                None => Err(IoError::MissingAttribute {
                    path: path.to_path_buf(),
                    feature: k,
                    attribute: attr.to_string(),
                    available: list(&names),
                }),
                Some(FieldValue::Numeric(v)) => Ok(*v),
                Some(FieldValue::Float(v)) => Ok(v.map(f64::from)),
                Some(FieldValue::Double(v)) | Some(FieldValue::Currency(v)) => Ok(Some(*v)),
                Some(FieldValue::Integer(v)) => Ok(Some(f64::from(*v))),
                Some(FieldValue::Character(None)) => Ok(None),
                Some(FieldValue::Character(Some(s))) => {
                    let t = s.trim();
                    if t.is_empty() {
                        Ok(None)
                    } else {
                        t.parse().map(Some).map_err(|_| bad(format!("the text {t:?}")))
                    }
                }
                Some(other) => Err(bad(format!("{other:?}"))),
            }
        })
        .collect()
}

/// The attribute `attribute` of each polygon of the layer as text (numbers as written by
/// Rust's `{}`), in the order of [`read_polygons`] (each part of a multi-part feature takes its
/// feature's value); `None` where the value is empty or null.
pub fn read_polygon_labels(path: &Path, attribute: &str) -> Result<Vec<Option<String>>, IoError> {
    check_exists(path)?;
    let per_feature: Vec<(usize, Option<String>)> = match ext_lower(path).as_str() {
        "shp" => {
            let shapes = read_shapes(path)?;
            let mut parts = Vec::with_capacity(shapes.len());
            for (k, s) in shapes.iter().enumerate() {
                let rings = match s {
                    Shape::Polygon(p) => poly_rings(p),
                    Shape::PolygonM(p) => poly_rings(p),
                    Shape::PolygonZ(p) => poly_rings(p),
                    other => return Err(wrong_type(path, k, &shape_name(other), "polygons")),
                };
                parts.push(assemble(path, k, rings)?.len());
            }
            let texts = dbf_texts(path, attribute, parts.len())?;
            parts.into_iter().zip(texts).collect()
        }
        "geojson" | "json" => {
            let root = parse_json(path)?;
            let mut out = Vec::new();
            for (k, (g, props)) in features(path, &root)?.into_iter().enumerate() {
                let mut polys = Vec::new();
                if let Some(g) = g {
                    geometry_polygons(path, k, g, &mut polys)?;
                }
                let empty = Map::new();
                let props = props.unwrap_or(&empty);
                let v = props.get(attribute).or_else(|| {
                    props
                        .iter()
                        .find(|(n, _)| n.eq_ignore_ascii_case(attribute))
                        .map(|(_, v)| v)
                });
                let text = match v {
                    None => {
                        let names: Vec<String> = props.keys().cloned().collect();
                        return Err(IoError::MissingAttribute {
                            path: path.to_path_buf(),
                            feature: k,
                            attribute: attribute.to_string(),
                            available: list(&names),
                        });
                    }
                    Some(Value::Null) => None,
                    Some(Value::String(s)) => Some(s.trim().to_string()),
                    Some(Value::Number(n)) => Some(n.to_string()),
                    Some(Value::Bool(b)) => Some(b.to_string()),
                    Some(other) => {
                        return Err(geom_err(
                            path,
                            format!(
                                "attribute `{attribute}` of feature {k} (counting from 0) is {other}, not a text or number"
                            ),
                        ));
                    }
                };
                out.push((polys.len(), text.filter(|t| !t.is_empty())));
            }
            out
        }
        ext => {
            return Err(IoError::UnsupportedExtension {
                path: path.to_path_buf(),
                ext: ext.to_string(),
                expected: POLY_EXT_HELP,
            });
        }
    };
    Ok(per_feature
        .into_iter()
        .flat_map(|(n, t)| std::iter::repeat_n(t, n))
        .collect())
}

/// The field `attr` of every record of the `.dbf` beside `path`, as text.
fn dbf_texts(path: &Path, attr: &str, n: usize) -> Result<Vec<Option<String>>, IoError> {
    use shapefile::dbase::FieldValue;
    let (records, field, _) = dbf_records(path, attr, n)?;
    records
        .iter()
        .enumerate()
        .map(|(k, rec)| {
            let t = match rec.get(&field) {
                None => None,
                Some(FieldValue::Character(s)) => s.clone(),
                Some(FieldValue::Memo(s)) => Some(s.clone()),
                Some(FieldValue::Numeric(v)) => v.map(|v| v.to_string()),
                Some(FieldValue::Float(v)) => v.map(|v| v.to_string()),
                Some(FieldValue::Double(v)) | Some(FieldValue::Currency(v)) => Some(v.to_string()),
                Some(FieldValue::Integer(v)) => Some(v.to_string()),
                Some(other) => {
                    return Err(geom_err(
                        path,
                        format!(
                            "attribute `{field}` of feature {k} (counting from 0) is {other:?}, not a text or number"
                        ),
                    ));
                }
            };
            Ok(t.map(|s| s.trim().to_string()).filter(|s| !s.is_empty()))
        })
        .collect()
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

fn read_shp_lines(path: &Path) -> Result<(Vec<Polyline>, Option<String>), IoError> {
    let shapes = read_shapes(path)?;
    let mut out = Vec::new();
    for (k, s) in shapes.iter().enumerate() {
        let parts: Vec<Vec<(f64, f64)>> = match s {
            Shape::Polyline(l) => l.parts().iter().map(|p| xy(p)).collect(),
            Shape::PolylineM(l) => l.parts().iter().map(|p| xy(p)).collect(),
            Shape::PolylineZ(l) => l.parts().iter().map(|p| xy(p)).collect(),
            Shape::NullShape => {
                return Err(geom_err(
                    path,
                    format!(
                        "feature {k} (counting from 0) has no geometry (null shape); delete it or draw its line"
                    ),
                ));
            }
            other => return Err(wrong_type(path, k, &shape_name(other), "lines")),
        };
        for p in parts {
            out.push(check_line(path, k, p)?);
        }
    }
    if out.is_empty() {
        return Err(geom_err(
            path,
            "the layer has no features; draw at least one line".into(),
        ));
    }
    Ok((out, read_prj(&path.with_extension("prj"))?))
}

// ---------------------------------------------------------------------------------------------
// GeoJSON

fn parse_json(path: &Path) -> Result<Value, IoError> {
    let text = read_text(path)?;
    serde_json::from_str(&text).map_err(|e| {
        let full = e.to_string();
        let msg = full
            .rfind(" at line ")
            .map_or(full.as_str(), |i| &full[..i])
            .to_string();
        IoError::Json {
            path: path.to_path_buf(),
            line: e.line(),
            column: e.column(),
            msg,
        }
    })
}

/// A feature's geometry (None if null) and properties.
type Feat<'a> = (Option<&'a Value>, Option<&'a Map<String, Value>>);

/// Features of a FeatureCollection, a single Feature, or a bare geometry.
fn features<'a>(path: &Path, root: &'a Value) -> Result<Vec<Feat<'a>>, IoError> {
    let ty = root.get("type").and_then(Value::as_str).unwrap_or("");
    let feature = |k: usize, f: &'a Value| -> Result<Feat<'a>, IoError> {
        if f.get("type").and_then(Value::as_str) != Some("Feature") {
            return Err(geom_err(
                path,
                format!(
                    "feature {k} (counting from 0) is not an object with \"type\": \"Feature\""
                ),
            ));
        }
        let g = f.get("geometry").filter(|g| !g.is_null());
        Ok((g, f.get("properties").and_then(Value::as_object)))
    };
    match ty {
        "FeatureCollection" => {
            let Some(fs) = root.get("features").and_then(Value::as_array) else {
                return Err(geom_err(
                    path,
                    "the FeatureCollection has no \"features\" array".into(),
                ));
            };
            fs.iter().enumerate().map(|(k, f)| feature(k, f)).collect()
        }
        "Feature" => Ok(vec![feature(0, root)?]),
        "Point" | "MultiPoint" | "LineString" | "MultiLineString" | "Polygon" | "MultiPolygon"
        | "GeometryCollection" => Ok(vec![(Some(root), None)]),
        _ => Err(geom_err(
            path,
            format!(
                "top-level \"type\" is {:?}; GeoJSON must be a FeatureCollection, a Feature or a geometry",
                root.get("type").unwrap_or(&Value::Null)
            ),
        )),
    }
}

fn position(path: &Path, k: usize, v: &Value) -> Result<(f64, f64), IoError> {
    match v.as_array().map(|a| a.as_slice()) {
        Some([x, y, ..]) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => Ok((x, y)),
            _ => Err(geom_err(
                path,
                format!("feature {k} (counting from 0): position {v} is not [x, y] numbers"),
            )),
        },
        _ => Err(geom_err(
            path,
            format!("feature {k} (counting from 0): position {v} is not [x, y]"),
        )),
    }
}

fn positions(path: &Path, k: usize, v: &Value) -> Result<Vec<(f64, f64)>, IoError> {
    let Some(a) = v.as_array() else {
        return Err(geom_err(
            path,
            format!("feature {k} (counting from 0): expected an array of positions, found {v}"),
        ));
    };
    a.iter().map(|p| position(path, k, p)).collect()
}

fn array<'a>(
    path: &Path,
    k: usize,
    v: Option<&'a Value>,
    what: &str,
) -> Result<&'a [Value], IoError> {
    v.and_then(Value::as_array)
        .map(|a| a.as_slice())
        .ok_or_else(|| {
            geom_err(
                path,
                format!(
                    "feature {k} (counting from 0): \"coordinates\" of the {what} must be an array"
                ),
            )
        })
}

/// Polygon rings (first outer, rest holes) of one GeoJSON polygon's coordinates.
fn polygon_rings(path: &Path, k: usize, v: &Value) -> Result<Vec<TaggedRing>, IoError> {
    array(path, k, Some(v), "Polygon")?
        .iter()
        .enumerate()
        .map(|(i, r)| Ok((i == 0, positions(path, k, r)?)))
        .collect()
}

fn geometry_polygons(
    path: &Path,
    k: usize,
    g: &Value,
    out: &mut Vec<Polygon>,
) -> Result<(), IoError> {
    let ty = g.get("type").and_then(Value::as_str).unwrap_or("(none)");
    let coords = g.get("coordinates");
    match ty {
        "Polygon" => {
            let rings = polygon_rings(path, k, coords.unwrap_or(&Value::Null))?;
            out.extend(assemble(path, k, rings)?);
        }
        "MultiPolygon" => {
            let parts = array(path, k, coords, "MultiPolygon")?;
            for p in parts {
                out.extend(assemble(path, k, polygon_rings(path, k, p)?)?);
            }
        }
        "GeometryCollection" => {
            for sub in array(path, k, g.get("geometries"), "GeometryCollection")? {
                geometry_polygons(path, k, sub, out)?;
            }
        }
        other => return Err(wrong_type(path, k, other, "polygons")),
    }
    Ok(())
}

fn geometry_lines(
    path: &Path,
    k: usize,
    g: &Value,
    out: &mut Vec<Polyline>,
) -> Result<(), IoError> {
    let ty = g.get("type").and_then(Value::as_str).unwrap_or("(none)");
    let coords = g.get("coordinates");
    match ty {
        "LineString" => out.push(check_line(
            path,
            k,
            positions(path, k, coords.unwrap_or(&Value::Null))?,
        )?),
        "MultiLineString" => {
            for l in array(path, k, coords, "MultiLineString")? {
                out.push(check_line(path, k, positions(path, k, l)?)?);
            }
        }
        "GeometryCollection" => {
            for sub in array(path, k, g.get("geometries"), "GeometryCollection")? {
                geometry_lines(path, k, sub, out)?;
            }
        }
        other => return Err(wrong_type(path, k, other, "lines")),
    }
    Ok(())
}

/// CRS from the legacy `crs` member: our `wkt` property, or an EPSG name/code.
fn geojson_crs(root: &Value) -> Option<String> {
    let c = root.get("crs")?;
    let props = c.get("properties")?;
    if let Some(w) = props.get("wkt").and_then(Value::as_str) {
        return Some(w.to_string());
    }
    let code = match c.get("type").and_then(Value::as_str)? {
        "name" => {
            let name = props.get("name")?.as_str()?;
            if name.ends_with("CRS84") {
                4326
            } else if name.contains("EPSG") {
                name.rsplit(':').next()?.trim().parse().ok()?
            } else {
                return None;
            }
        }
        "EPSG" => props
            .get("code")?
            .as_u64()
            .and_then(|c| u32::try_from(c).ok())?,
        _ => return None,
    };
    Some(crs::wkt_for_epsg(code))
}

fn read_geojson_polygons(path: &Path, attribute: Option<&str>) -> Result<VectorLayer, IoError> {
    let root = parse_json(path)?;
    let feats = features(path, &root)?;
    if feats.is_empty() {
        return Err(geom_err(
            path,
            "the layer has no features; draw at least one polygon".into(),
        ));
    }
    let mut layer = VectorLayer {
        crs_wkt: geojson_crs(&root),
        ..Default::default()
    };
    for (k, (g, props)) in feats.into_iter().enumerate() {
        let Some(g) = g else {
            return Err(geom_err(
                path,
                format!(
                    "feature {k} (counting from 0) has no geometry (null); delete it or draw its polygon"
                ),
            ));
        };
        let value = match attribute {
            None => None,
            Some(attr) => property_value(path, k, props, attr)?,
        };
        let mut polys = Vec::new();
        geometry_polygons(path, k, g, &mut polys)?;
        for p in polys {
            layer.polygons.push(p);
            layer.values.push(value);
        }
    }
    Ok(layer)
}

fn property_value(
    path: &Path,
    k: usize,
    props: Option<&Map<String, Value>>,
    attr: &str,
) -> Result<Option<f64>, IoError> {
    let empty = Map::new();
    let props = props.unwrap_or(&empty);
    let v = props.get(attr).or_else(|| {
        props
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(attr))
            .map(|(_, v)| v)
    });
    let Some(v) = v else {
        let names: Vec<String> = props.keys().cloned().collect();
        return Err(IoError::MissingAttribute {
            path: path.to_path_buf(),
            feature: k,
            attribute: attr.to_string(),
            available: list(&names),
        });
    };
    let bad = || {
        geom_err(
            path,
            format!(
                "attribute `{attr}` of feature {k} (counting from 0) is {v}, not a number; enter a number"
            ),
        )
    };
    match v {
        Value::Null => Ok(None),
        Value::Number(n) => n.as_f64().map(Some).ok_or_else(bad),
        Value::String(s) if s.trim().is_empty() => Ok(None),
        Value::String(s) => s.trim().parse().map(Some).map_err(|_| bad()),
        _ => Err(bad()),
    }
}

fn read_geojson_lines(path: &Path) -> Result<(Vec<Polyline>, Option<String>), IoError> {
    let root = parse_json(path)?;
    let mut out = Vec::new();
    for (k, (g, _)) in features(path, &root)?.into_iter().enumerate() {
        let Some(g) = g else {
            return Err(geom_err(
                path,
                format!(
                    "feature {k} (counting from 0) has no geometry (null); delete it or draw its line"
                ),
            ));
        };
        geometry_lines(path, k, g, &mut out)?;
    }
    if out.is_empty() {
        return Err(geom_err(
            path,
            "the layer has no features; draw at least one line".into(),
        ));
    }
    Ok((out, geojson_crs(&root)))
}

/// Writes polygons as a GeoJSON FeatureCollection (rings closed), atomically, in the DEM's CRS.
/// The CRS goes into the `crs` member of GeoJSON 2008, which GDAL, QGIS and fiona read: named
/// by its EPSG URN where the code is known, else by its WKT, with the full WKT in an extra `wkt`
/// property that [`read_polygons`] prefers. RFC 7946 dropped `crs` and fixes WGS 84; the
/// outlines stay in the DEM's CRS because they are exact cell edges of the rasters beside them
/// (README, "GIS outputs", says how to convert them for an RFC 7946-only reader).
pub fn write_polygons_geojson(
    path: &Path,
    polys: &[Polygon],
    crs_wkt: Option<&str>,
) -> Result<(), IoError> {
    let features: Vec<(&Polygon, Vec<(&str, f64)>)> = polys.iter().map(|p| (p, vec![])).collect();
    write_features_geojson(path, &features, crs_wkt)
}

/// [`write_polygons_geojson`] with numeric properties per polygon (e.g. the probability level
/// of a contour), so that QGIS can style or filter the features by them.
pub fn write_features_geojson(
    path: &Path,
    features_in: &[(&Polygon, Vec<(&str, f64)>)],
    crs_wkt: Option<&str>,
) -> Result<(), IoError> {
    let mut features = Vec::with_capacity(features_in.len());
    for (k, (p, props)) in features_in.iter().enumerate() {
        if p.rings
            .iter()
            .flatten()
            .any(|(x, y)| !(x.is_finite() && y.is_finite()))
        {
            return Err(geom_err(
                path,
                format!("cannot write polygon {k}: it has a non-finite coordinate"),
            ));
        }
        let rings: Vec<Value> = p
            .rings
            .iter()
            .map(|r| {
                let mut pts: Vec<Value> = r.iter().map(|&(x, y)| json!([x, y])).collect();
                if let (Some(a), Some(b)) = (r.first(), r.last())
                    && a != b
                {
                    pts.push(json!([a.0, a.1]));
                }
                Value::Array(pts)
            })
            .collect();
        let mut properties = Map::new();
        for (name, v) in props {
            if !v.is_finite() {
                return Err(geom_err(
                    path,
                    format!("cannot write polygon {k}: property `{name}` is {v}"),
                ));
            }
            properties.insert((*name).to_string(), json!(v));
        }
        features.push(json!({
            "type": "Feature",
            "properties": properties,
            "geometry": { "type": "Polygon", "coordinates": rings },
        }));
    }
    let mut root = Map::new();
    root.insert("type".into(), json!("FeatureCollection"));
    if let Some(wkt) = crs_wkt {
        // GDAL takes the name as any CRS text it reads: the EPSG URN where the code is known,
        // else the WKT itself.
        let name = crs::epsg_of(wkt).map_or(wkt.to_string(), |code| {
            format!("urn:ogc:def:crs:EPSG::{code}")
        });
        let crs = json!({ "type": "name", "properties": { "name": name, "wkt": wkt } });
        root.insert("crs".into(), crs);
    }
    root.insert("features".into(), Value::Array(features));
    let root = Value::Object(root);
    write_with_atomic(path, |w| {
        serde_json::to_writer(&mut *w, &root).map_err(std::io::Error::other)?;
        w.write_all(b"\n")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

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
