//! The GeoJSON side of the vector readers, walked as plain JSON so that every problem names
//! the feature and the fix; and the GeoJSON writers.

use super::{Kind, Layer, Part, TaggedRing, Vertex, geom_err, list, no_features, wrong_type};
use crate::io::{IoError, crs, read_text, write_with_atomic};
use granava_core::terrain::Polygon;
use serde_json::{Map, Value, json};
use std::path::Path;

/// [`super::read_layer`] for a GeoJSON file.
pub(super) fn layer<T>(
    path: &Path,
    kind: Kind,
    attributes: &[&str],
    label: Option<&str>,
    build: &mut impl FnMut(usize, Part) -> Result<Vec<T>, IoError>,
) -> Result<Layer<T>, IoError> {
    let root = parse_json(path)?;
    let feats = features(path, &root)?;
    if feats.is_empty() {
        return Err(no_features(path, kind));
    }
    let mut items = Vec::new();
    let mut values = Vec::with_capacity(feats.len());
    let mut labels = Vec::new();
    for (k, (g, props)) in feats.into_iter().enumerate() {
        let Some(g) = g else {
            return Err(geom_err(
                path,
                format!(
                    "feature {k} (counting from 0) has no geometry (null); delete it or draw its {}",
                    kind.names().1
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
    Ok(Layer {
        items,
        values,
        labels,
        crs_wkt: geojson_crs(&root),
    })
}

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

/// The attribute `attr` of feature `k` (its name exactly, else ignoring case); a feature
/// without it is refused naming the attributes it has.
fn property<'a>(
    path: &Path,
    k: usize,
    props: Option<&'a Map<String, Value>>,
    attr: &str,
) -> Result<&'a Value, IoError> {
    let missing = || IoError::MissingAttribute {
        path: path.to_path_buf(),
        feature: k,
        attribute: attr.to_string(),
        available: list(&props.map_or_else(Vec::new, |p| p.keys().cloned().collect())),
    };
    let props = props.ok_or_else(missing)?;
    props
        .get(attr)
        .or_else(|| {
            props
                .iter()
                .find(|(n, _)| n.eq_ignore_ascii_case(attr))
                .map(|(_, v)| v)
        })
        .ok_or_else(missing)
}

fn property_value(
    path: &Path,
    k: usize,
    props: Option<&Map<String, Value>>,
    attr: &str,
) -> Result<Option<f64>, IoError> {
    let v = property(path, k, props, attr)?;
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

/// The attribute `attr` of GeoJSON feature `k` as text (numbers and booleans as written), `None`
/// where it is null or empty; a feature without it is refused naming the attributes it has.
fn property_text(
    path: &Path,
    k: usize,
    props: Option<&Map<String, Value>>,
    attr: &str,
) -> Result<Option<String>, IoError> {
    let text = match property(path, k, props, attr)? {
        Value::Null => None,
        Value::String(s) => Some(s.trim().to_string()),
        Value::Number(n) => Some(n.to_string()),
        Value::Bool(b) => Some(b.to_string()),
        other => {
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
