//! The shapefile side of the vector readers: the `.shp` checked against its sizes before the
//! reader trusts a count, its shapes as parts of a kind, the `.dbf` attributes.

use super::{
    Kind, Layer, Part, TaggedRing, check_exists, geom_err, list, no_features, shp_err, wrong_type,
};
use crate::io::{IoError, read_prj};
use shapefile::record::polygon::GenericPolygon;
use shapefile::record::traits::HasXY;
use shapefile::{Shape, ShapeReader};
use std::path::Path;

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

/// [`super::read_layer`] for a shapefile.
pub(super) fn layer<T>(
    path: &Path,
    kind: Kind,
    attributes: &[&str],
    label: Option<&str>,
    build: &mut impl FnMut(usize, Part) -> Result<Vec<T>, IoError>,
) -> Result<Layer<T>, IoError> {
    let shapes = read_shapes(path)?;
    let mut items = Vec::new();
    for (k, s) in shapes.iter().enumerate() {
        for part in shape_parts(path, k, s, kind)? {
            items.extend(build(k, part)?.into_iter().map(|t| (k, t)));
        }
    }
    if shapes.is_empty() {
        return Err(no_features(path, kind));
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
    Ok(Layer {
        items,
        values,
        labels,
        crs_wkt: read_prj(&path.with_extension("prj"))?,
    })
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
