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
    let (plural, one) = kind.names();
    let none = || {
        geom_err(
            path,
            format!("the layer has no features; draw at least one {one}"),
        )
    };
    let mut items = Vec::new();
    let (values, labels, crs_wkt) = match ext_lower(path).as_str() {
        "shp" => {
            let shapes = read_shapes(path)?;
            for (k, s) in shapes.iter().enumerate() {
                for part in shape_parts(path, k, s, kind)? {
                    items.extend(build(k, part)?.into_iter().map(|t| (k, t)));
                }
            }
            if shapes.is_empty() {
                return Err(none());
            }
            let cols = attributes
                .iter()
                .map(|a| dbf_values(path, a, shapes.len()))
                .collect::<Result<Vec<_>, _>>()?;
            let values = (0..shapes.len())
                .map(|k| cols.iter().map(|c| c[k]).collect())
                .collect();
            let labels = match label {
                Some(a) => dbf_texts(path, a, shapes.len())?,
                None => Vec::new(),
            };
            (values, labels, read_prj(&path.with_extension("prj"))?)
        }
        "geojson" | "json" => {
            let root = parse_json(path)?;
            let feats = features(path, &root)?;
            if feats.is_empty() {
                return Err(none());
            }
            let mut values = Vec::with_capacity(feats.len());
            let mut labels = Vec::new();
            for (k, (g, props)) in feats.into_iter().enumerate() {
                let Some(g) = g else {
                    return Err(geom_err(
                        path,
                        format!(
                            "feature {k} (counting from 0) has no geometry (null); delete it or draw its {one}"
                        ),
                    ));
                };
                values.push(
                    attributes
                        .iter()
                        .map(|a| property_value(path, k, props, a))
                        .collect::<Result<Vec<_>, _>>()?,
                );
                if let Some(a) = label {
                    labels.push(property_text(path, k, props, a)?);
                }
                let mut parts = Vec::new();
                geometry_parts(path, k, g, kind, &mut parts)?;
                for part in parts {
                    items.extend(build(k, part)?.into_iter().map(|t| (k, t)));
                }
            }
            (values, labels, geojson_crs(&root))
        }
        ext => {
            return Err(IoError::UnsupportedExtension {
                path: path.to_path_buf(),
                ext: ext.to_string(),
                expected: kind.help(),
            });
        }
    };
    if items.is_empty() {
        return Err(geom_err(
            path,
            format!("the layer's features hold no {plural}; draw at least one {one}"),
        ));
    }
    Ok(Layer {
        items,
        values,
        labels,
        crs_wkt,
    })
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

/// The parts of shape `k` of `kind` (a polygon shape is one part: all its rings); a null
/// shape or one of another kind is refused naming the feature.
fn shape_parts(path: &Path, k: usize, s: &Shape, kind: Kind) -> Result<Vec<Part>, IoError> {
    let xy_only =
        |p: Vec<(f64, f64)>| Part::Line(p.into_iter().map(|(x, y)| (x, y, None)).collect());
    Ok(match (kind, s) {
        (Kind::Polygons, Shape::Polygon(p)) => vec![Part::Rings(poly_rings(p))],
        (Kind::Polygons, Shape::PolygonM(p)) => vec![Part::Rings(poly_rings(p))],
        (Kind::Polygons, Shape::PolygonZ(p)) => vec![Part::Rings(poly_rings(p))],
        (Kind::Lines, Shape::Polyline(l)) => l.parts().iter().map(|p| xy_only(xy(p))).collect(),
        (Kind::Lines, Shape::PolylineM(l)) => l.parts().iter().map(|p| xy_only(xy(p))).collect(),
        (Kind::Lines, Shape::PolylineZ(l)) => l
            .parts()
            .iter()
            .map(|p| Part::Line(p.iter().map(|q| (q.x, q.y, Some(q.z))).collect()))
            .collect(),
        (_, Shape::NullShape) => {
            return Err(geom_err(
                path,
                format!(
                    "feature {k} (counting from 0) has no geometry (null shape); delete it or draw its {}",
                    kind.names().1
                ),
            ));
        }
        (_, other) => return Err(wrong_type(path, k, &shape_name(other), kind.names().0)),
    })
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

/// The attribute `attr` of GeoJSON feature `k` as text (numbers and booleans as written), `None`
/// where it is null or empty; a feature without it is refused naming the attributes it has.
fn property_text(
    path: &Path,
    k: usize,
    props: Option<&Map<String, Value>>,
    attr: &str,
) -> Result<Option<String>, IoError> {
    let empty = Map::new();
    let props = props.unwrap_or(&empty);
    let v = props.get(attr).or_else(|| {
        props
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(attr))
            .map(|(_, v)| v)
    });
    let text = match v {
        None => {
            let names: Vec<String> = props.keys().cloned().collect();
            return Err(IoError::MissingAttribute {
                path: path.to_path_buf(),
                feature: k,
                attribute: attr.to_string(),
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
                    "attribute `{attr}` of feature {k} (counting from 0) is {other}, not a text or number"
                ),
            ));
        }
    };
    Ok(text.filter(|t| !t.is_empty()))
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

/// The parts of `kind` in GeoJSON geometry `g` of feature `k`, appended to `out` in order
/// (a Polygon is one part, a MultiPolygon one per polygon, a LineString one, a
/// MultiLineString one per line, a GeometryCollection its members'); another type is refused.
fn geometry_parts(
    path: &Path,
    k: usize,
    g: &Value,
    kind: Kind,
    out: &mut Vec<Part>,
) -> Result<(), IoError> {
    let ty = g.get("type").and_then(Value::as_str).unwrap_or("(none)");
    let coords = g.get("coordinates");
    match (kind, ty) {
        (Kind::Polygons, "Polygon") => out.push(Part::Rings(polygon_rings(
            path,
            k,
            coords.unwrap_or(&Value::Null),
        )?)),
        (Kind::Polygons, "MultiPolygon") => {
            for p in array(path, k, coords, "MultiPolygon")? {
                out.push(Part::Rings(polygon_rings(path, k, p)?));
            }
        }
        (Kind::Lines, "LineString") => out.push(Part::Line(positions_z(
            path,
            k,
            coords.unwrap_or(&Value::Null),
        )?)),
        (Kind::Lines, "MultiLineString") => {
            for l in array(path, k, coords, "MultiLineString")? {
                out.push(Part::Line(positions_z(path, k, l)?));
            }
        }
        (_, "GeometryCollection") => {
            for sub in array(path, k, g.get("geometries"), "GeometryCollection")? {
                geometry_parts(path, k, sub, kind, out)?;
            }
        }
        (_, other) => return Err(wrong_type(path, k, other, kind.names().0)),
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
