//! Bad input gives a clear `IoError` (file, place, fix), never a panic; and round trips keep
//! geometry, values and CRS.

use crate::common;

use granava::io::{
    self, IoError, RasterFormat, crs_equivalent, epsg_of, read_dem, read_lines, read_polygons,
    write_polygons_geojson, write_raster,
};
use granava::terrain::{GridGeom, Polygon, Raster};
use std::path::{Path, PathBuf};

const ESRI_31287: &str = r#"PROJCS["MGI_Austria_Lambert",GEOGCS["GCS_MGI",DATUM["D_MGI",SPHEROID["Bessel_1841",6377397.155,299.1528128]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]],PROJECTION["Lambert_Conformal_Conic"],PARAMETER["False_Easting",400000.0],PARAMETER["False_Northing",400000.0],PARAMETER["Central_Meridian",13.3333333333333],PARAMETER["Standard_Parallel_1",49.0],PARAMETER["Standard_Parallel_2",46.0],PARAMETER["Latitude_Of_Origin",47.5],UNIT["Meter",1.0]]"#;

const HEAD: &str =
    "ncols 3\nnrows 2\nxllcorner 100\nyllcorner 200\ncellsize 5\nNODATA_value -9999\n";

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// Reads an ASCII grid from text and returns the error message, checking it names the file.
fn asc_err(text: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "dem.asc", text);
    let e = read_dem(&p).expect_err("bad grid must be refused");
    let msg = e.to_string();
    assert!(
        msg.contains("dem.asc"),
        "error does not name the file: {msg}"
    );
    assert_eq!(e.path(), p.as_path());
    msg
}

#[test]
fn ascii_missing_ncols() {
    let m = asc_err("nrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n3 4\n");
    assert!(m.contains("`ncols`") && m.contains("line 5"), "{m}");
}

#[test]
fn ascii_non_numeric_header_value() {
    let m = asc_err("ncols 2\nnrows 2\nxllcorner abc\nyllcorner 0\ncellsize 1\n1 2\n3 4\n");
    assert!(
        m.contains("line 3") && m.contains("`abc`") && m.contains("not a number"),
        "{m}"
    );
}

#[test]
fn ascii_negative_cellsize() {
    let m = asc_err("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize -5\n1 2\n3 4\n");
    assert!(m.contains("line 5") && m.contains("positive"), "{m}");
}

#[test]
fn ascii_unknown_key_and_missing_value() {
    let m = asc_err("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ncelsize 1\n1 2\n3 4\n");
    assert!(
        m.contains("unknown key `celsize`") && m.contains("line 5"),
        "{m}"
    );
    let m = asc_err("ncols 2\nnrows\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n3 4\n");
    assert!(
        m.contains("`nrows` has no value") && m.contains("line 2"),
        "{m}"
    );
}

#[test]
fn ascii_dx_dy_only_if_equal() {
    let m = asc_err("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ndx 5\ndy 4\n1 2\n3 4\n");
    assert!(m.contains("non-square") && m.contains("gdalwarp"), "{m}");
    let m = asc_err("ncols 2\nnrows 2\nxllcorner 0\nyllcorner 0\ndx 5\n1 2\n3 4\n");
    assert!(
        m.contains("`dy`") || m.contains("both `dx` and `dy`"),
        "{m}"
    );
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "ok.asc",
        "NCOLS 2\nNROWS 2\nXLLCENTER 2.5\nYLLCENTER 2.5\nDX 5\nDY 5\n1 2\n3 4\n",
    );
    let r = read_dem(&p).unwrap();
    assert_eq!((r.geom.x_min, r.geom.y_min, r.geom.cell), (0.0, 0.0, 5.0));
}

#[test]
fn ascii_too_few_values() {
    let m = asc_err(&format!("{HEAD}1 2 3\n4 5\n"));
    assert!(
        m.contains("expected") && m.contains("= 6 values, found 5"),
        "{m}"
    );
    assert!(m.contains("row 2, column 2"), "{m}");
}

#[test]
fn ascii_too_many_values() {
    let m = asc_err(&format!("{HEAD}1 2 3\n4 5 6\n7\n"));
    assert!(
        m.contains("= 6 values, found 7") && m.contains("line 9"),
        "{m}"
    );
}

#[test]
fn ascii_nan_and_inf_values_name_row_and_column() {
    let m = asc_err(&format!("{HEAD}1 2 3\n4 NaN 6\n"));
    assert!(
        m.contains("`NaN`") && m.contains("row 2, column 2") && m.contains("line 8"),
        "{m}"
    );
    let m = asc_err(&format!("{HEAD}1 2 inf\n4 5 6\n"));
    assert!(m.contains("`inf`") && m.contains("row 1, column 3"), "{m}");
    let m = asc_err(&format!("{HEAD}1 2 3\n4 5 x6\n"));
    assert!(
        m.contains("`x6`") && m.contains("row 2, column 3") && m.contains("not a number"),
        "{m}"
    );
}

#[test]
fn ascii_all_nodata() {
    let m = asc_err(&format!("{HEAD}-9999 -9999 -9999\n-9999 -9999 -9999\n"));
    assert!(m.contains("NODATA"), "{m}");
}

#[test]
fn ascii_header_promising_huge_grid_is_refused_without_allocating() {
    let m =
        asc_err("ncols 100000000\nnrows 100000000\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2\n");
    assert!(m.contains("found 2"), "{m}");
}

#[test]
fn missing_file_names_path() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nowhere/dem.asc");
    let e = read_dem(&p).unwrap_err();
    assert!(matches!(e, IoError::NotFound { .. }));
    assert!(e.to_string().contains("nowhere/dem.asc") && e.to_string().contains("not found"));
    let e = read_polygons(&dir.path().join("rel.shp"), None).unwrap_err();
    assert!(matches!(e, IoError::NotFound { .. }), "{e}");
    let e = read_lines(&dir.path().join("l.geojson")).unwrap_err();
    assert!(matches!(e, IoError::NotFound { .. }), "{e}");
}

#[test]
fn unsupported_extension() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "dem.xyz", "1 2 3\n");
    let e = read_dem(&p).unwrap_err().to_string();
    assert!(
        e.contains("dem.xyz") && e.contains("`xyz`") && e.contains(".asc"),
        "{e}"
    );
    let p = write(dir.path(), "rel.kml", "<kml/>");
    let e = read_polygons(&p, None).unwrap_err().to_string();
    assert!(e.contains("rel.kml") && e.contains(".geojson"), "{e}");
}

#[test]
fn not_a_tiff() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "dem.tif", "this is not a tiff");
    let e = read_dem(&p).unwrap_err().to_string();
    assert!(e.contains("dem.tif") && e.contains("GeoTIFF"), "{e}");
}

#[test]
fn shapefile_of_points_where_polygons_expected() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rel.shp");
    {
        let w = shapefile::ShapeWriter::from_path(&p).unwrap();
        w.write_shapes(&[shapefile::Point::new(1.0, 2.0)]).unwrap();
    }
    let e = read_polygons(&p, None).unwrap_err().to_string();
    assert!(
        e.contains("rel.shp") && e.contains("Point") && e.contains("polygons are expected"),
        "{e}"
    );
    let e = read_lines(&p).unwrap_err().to_string();
    assert!(e.contains("lines are expected"), "{e}");
}

/// A damaged part index (found by `tests/fuzz_readers.rs`): the first part starting before
/// point 0 made the shapefile reader size that part at two billion points.
#[test]
fn shapefile_part_indices_out_of_order_are_refused_without_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rel.shp");
    {
        let ring = vec![
            shapefile::Point::new(0.0, 0.0),
            shapefile::Point::new(0.0, 10.0),
            shapefile::Point::new(10.0, 10.0),
            shapefile::Point::new(0.0, 0.0),
        ];
        let w = shapefile::ShapeWriter::from_path(&p).unwrap();
        w.write_shapes(&[shapefile::Polygon::new(shapefile::PolygonRing::Outer(ring))])
            .unwrap();
    }
    let good = std::fs::read(&p).unwrap();
    assert!(read_polygons(&p, None).is_ok());
    // The first part index sits after the 100-byte file header, the 8-byte record header,
    // the shape type, the box, and the part and point counts.
    let first_index = 100 + 8 + 4 + 32 + 4 + 4;
    for bad in [-2_130_706_432_i32, -1, 1, 5] {
        let mut b = good.clone();
        b[first_index..first_index + 4].copy_from_slice(&bad.to_le_bytes());
        std::fs::write(&p, &b).unwrap();
        let e = read_polygons(&p, None).unwrap_err().to_string();
        assert!(
            e.contains("rel.shp") && e.contains("part indices") && e.contains("re-export"),
            "first index {bad}: {e}"
        );
    }
}

#[test]
fn geojson_syntax_error_has_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "rel.geojson",
        "{\n  \"type\": \"FeatureCollection\",\n  \"features\": [\n    { \"type\": \"Feature\" ]\n}\n",
    );
    let e = read_polygons(&p, None).unwrap_err();
    match &e {
        IoError::Json { line, column, .. } => assert_eq!((*line, *column), (4, 25), "{e}"),
        other => panic!("expected a JSON error, got {other}"),
    }
    assert!(e.to_string().contains("line 4, column 25") && e.to_string().contains("rel.geojson"));
}

#[test]
fn empty_polygon() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "rel.geojson",
        r#"{"type":"FeatureCollection","features":[
            {"type":"Feature","properties":{},"geometry":{"type":"Polygon","coordinates":[[[0,0],[1,0],[1,1],[0,0]]]}},
            {"type":"Feature","properties":{},"geometry":{"type":"Polygon","coordinates":[]}}]}"#,
    );
    let e = read_polygons(&p, None).unwrap_err().to_string();
    assert!(
        e.contains("feature 1") && e.contains("empty polygon"),
        "{e}"
    );
    let p = write(
        dir.path(),
        "deg.geojson",
        r#"{"type":"Polygon","coordinates":[[[0,0],[1,1],[0,0]]]}"#,
    );
    let e = read_polygons(&p, None).unwrap_err().to_string();
    assert!(e.contains("feature 0") && e.contains("degenerate"), "{e}");
    let p = write(
        dir.path(),
        "none.geojson",
        r#"{"type":"FeatureCollection","features":[]}"#,
    );
    let e = read_polygons(&p, None).unwrap_err().to_string();
    assert!(e.contains("no features"), "{e}");
}

#[test]
fn geojson_lines_where_polygons_expected_and_missing_attribute() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "rel.geojson",
        r#"{"type":"Feature","properties":{"d":1},"geometry":{"type":"LineString","coordinates":[[0,0],[1,1]]}}"#,
    );
    let e = read_polygons(&p, None).unwrap_err().to_string();
    assert!(
        e.contains("LineString") && e.contains("polygons are expected"),
        "{e}"
    );
    let (lines, crs) = read_lines(&p).unwrap();
    assert_eq!(lines.len(), 1);
    assert!(crs.is_none());

    let p = write(
        dir.path(),
        "rel2.geojson",
        r#"{"type":"FeatureCollection","features":[
          {"type":"Feature","properties":{"thickness":1.0},"geometry":{"type":"Polygon","coordinates":[[[0,0],[1,0],[1,1]]]}},
          {"type":"Feature","properties":{"depth":2.0,"name":"b"},"geometry":{"type":"Polygon","coordinates":[[[0,0],[1,0],[1,1]]]}}]}"#,
    );
    let e = read_polygons(&p, Some("thickness")).unwrap_err();
    assert!(
        matches!(e, IoError::MissingAttribute { feature: 1, .. }),
        "{e}"
    );
    let m = e.to_string();
    assert!(
        m.contains("`thickness`") && m.contains("`depth`") && m.contains("`name`"),
        "{m}"
    );
    let e = read_polygons(&p, Some("name")).unwrap_err().to_string();
    assert!(e.contains("feature 0"), "{e}");
}

fn sample_raster(crs: Option<&str>) -> Raster<f64> {
    let mut geom = GridGeom::new(4, 3, 176973.4379983592, 376237.83637616294, 4.997688906601);
    geom.crs_wkt = crs.map(str::to_string);
    let mut r = Raster::filled(geom, 0.0);
    for (k, v) in r.data.iter_mut().enumerate() {
        *v = 1000.0 + k as f64 * 1.25 + 1.0 / 3.0;
    }
    r.data[5] = f64::NAN;
    r
}

#[test]
fn ascii_round_trip_with_nan_and_prj() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("sub/out.asc");
    let r = sample_raster(Some(ESRI_31287));
    write_raster(&p, &r, RasterFormat::Ascii).unwrap();
    assert!(dir.path().join("sub/out.prj").exists());
    let back = read_dem(&p).unwrap();
    // The .prj is the input's ESRI text with its EPSG code stated (for QGIS and GDAL), the
    // same CRS.
    let wkt = back.geom.crs_wkt.as_deref().unwrap();
    assert_eq!(wkt, io::crs::with_authority(ESRI_31287));
    assert!(wkt.contains(r#"AUTHORITY["EPSG","31287"]"#), "{wkt}");
    assert!(crs_equivalent(wkt, ESRI_31287));
    let mut same_crs = back.geom.clone();
    same_crs.crs_wkt = r.geom.crs_wkt.clone();
    assert_eq!(same_crs, r.geom);
    for (a, b) in r.data.iter().zip(&back.data) {
        assert!(a == b || (a.is_nan() && b.is_nan()), "{a} vs {b}");
    }
    // North-up in the file: the first data row is the top (last) memory row.
    let text = std::fs::read_to_string(&p).unwrap();
    let first = text.lines().nth(6).unwrap();
    assert!(first.starts_with(&format!("{}", r.get(0, 2))), "{first}");
}

#[test]
fn geotiff_round_trip_geometry_values_and_crs() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("out.tif");
    let r = sample_raster(Some(ESRI_31287));
    // A stale sidecar from an earlier write must not survive to override the keys.
    let pam = dir.path().join("out.tif.aux.xml");
    std::fs::write(
        &pam,
        "<PAMDataset><SRS>LOCAL_CS[\"stale\"]</SRS></PAMDataset>",
    )
    .unwrap();
    write_raster(&p, &r, RasterFormat::GeoTiff).unwrap();
    // #37 item 3: the EPSG code is in the GeoKeys and no sidecar overrides it (GDAL prefers a
    // sidecar's SRS, and QGIS then shows a custom CRS instead of EPSG:31287).
    assert!(
        !pam.exists(),
        "a sidecar was written beside an EPSG-coded GeoTIFF"
    );
    let back = read_dem(&p).unwrap();
    let (g, h) = (&r.geom, &back.geom);
    assert_eq!((g.ncols, g.nrows), (h.ncols, h.nrows));
    assert!((g.x_min - h.x_min).abs() < 1e-6 && (g.y_min - h.y_min).abs() < 1e-6);
    assert!((g.cell - h.cell).abs() < 1e-12);
    for (a, b) in r.data.iter().zip(&back.data) {
        assert!(
            ((*a as f32) as f64 == *b) || (a.is_nan() && b.is_nan()),
            "{a} vs {b}"
        );
    }
    let wkt = back.geom.crs_wkt.unwrap();
    assert_eq!(epsg_of(&wkt), Some(31287));
    assert!(crs_equivalent(&wkt, ESRI_31287));

    // A CRS without a known EPSG code survives whole through the ESRI PE string, no sidecar.
    let custom = ESRI_31287.replace("MGI_Austria_Lambert", "my_lambert");
    let p2 = dir.path().join("custom.tif");
    write_raster(&p2, &sample_raster(Some(&custom)), RasterFormat::GeoTiff).unwrap();
    assert!(!dir.path().join("custom.tif.aux.xml").exists());
    assert_eq!(
        read_dem(&p2).unwrap().geom.crs_wkt.as_deref(),
        Some(custom.as_str())
    );
    // One the citation cannot hold as it is (not ASCII) goes to the sidecar, which adds it.
    let accented = ESRI_31287.replace("MGI_Austria_Lambert", "Lambert_Österreich");
    let p4 = dir.path().join("accented.tif");
    write_raster(&p4, &sample_raster(Some(&accented)), RasterFormat::GeoTiff).unwrap();
    assert!(dir.path().join("accented.tif.aux.xml").exists());
    assert_eq!(
        read_dem(&p4).unwrap().geom.crs_wkt.as_deref(),
        Some(accented.as_str())
    );

    // No CRS: no sidecar, and none read back.
    let p3 = dir.path().join("nocrs.tif");
    write_raster(&p3, &sample_raster(None), RasterFormat::GeoTiff).unwrap();
    assert!(!dir.path().join("nocrs.tif.aux.xml").exists());
    assert_eq!(read_dem(&p3).unwrap().geom.crs_wkt, None);
}

#[test]
fn write_raster_refuses_inconsistent_data() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = sample_raster(None);
    r.data.pop();
    let e = write_raster(&dir.path().join("x.asc"), &r, RasterFormat::Ascii).unwrap_err();
    assert!(e.to_string().contains("expected 12"), "{e}");
}

#[test]
fn shapefile_polygon_with_attribute_and_prj() {
    use shapefile::dbase::{self, FieldName, FieldValue, Record};
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rel.shp");
    let outer = vec![
        shapefile::Point::new(0.0, 0.0),
        shapefile::Point::new(0.0, 10.0),
        shapefile::Point::new(10.0, 10.0),
        shapefile::Point::new(10.0, 0.0),
        shapefile::Point::new(0.0, 0.0),
    ];
    let hole = vec![
        shapefile::Point::new(2.0, 2.0),
        shapefile::Point::new(4.0, 2.0),
        shapefile::Point::new(4.0, 4.0),
        shapefile::Point::new(2.0, 4.0),
        shapefile::Point::new(2.0, 2.0),
    ];
    let far = vec![
        shapefile::Point::new(20.0, 0.0),
        shapefile::Point::new(20.0, 5.0),
        shapefile::Point::new(25.0, 5.0),
        shapefile::Point::new(20.0, 0.0),
    ];
    let poly = shapefile::Polygon::with_rings(vec![
        shapefile::PolygonRing::Outer(outer),
        shapefile::PolygonRing::Inner(hole),
        shapefile::PolygonRing::Outer(far),
    ]);
    let single = shapefile::Polygon::new(shapefile::PolygonRing::Outer(vec![
        shapefile::Point::new(50.0, 50.0),
        shapefile::Point::new(50.0, 60.0),
        shapefile::Point::new(60.0, 60.0),
        shapefile::Point::new(50.0, 50.0),
    ]));
    {
        let table = dbase::TableWriterBuilder::new()
            .add_numeric_field(FieldName::try_from("thickness").unwrap(), 10, 3)
            .add_character_field(FieldName::try_from("name").unwrap(), 20);
        let mut w = shapefile::Writer::from_path(&p, table).unwrap();
        let mut rec = Record::default();
        rec.insert("thickness".into(), FieldValue::Numeric(Some(1.5)));
        rec.insert("name".into(), FieldValue::Character(Some("a".into())));
        w.write_shape_and_record(&poly, &rec).unwrap();
        let mut rec = Record::default();
        rec.insert("thickness".into(), FieldValue::Numeric(None));
        rec.insert("name".into(), FieldValue::Character(Some("b".into())));
        w.write_shape_and_record(&single, &rec).unwrap();
    }
    std::fs::write(dir.path().join("rel.prj"), ESRI_31287).unwrap();

    let layer = read_polygons(&p, Some("THICKNESS")).unwrap();
    assert_eq!(layer.polygons.len(), 3);
    assert_eq!(layer.values, vec![Some(1.5), Some(1.5), None]);
    assert_eq!(layer.polygons[0].rings.len(), 2);
    assert!((layer.polygons[0].area() - 96.0).abs() < 1e-9);
    assert!(!layer.polygons[0].contains(3.0, 3.0) && layer.polygons[0].contains(5.0, 5.0));
    assert_eq!(layer.crs_wkt.as_deref(), Some(ESRI_31287));

    let e = read_polygons(&p, Some("depth")).unwrap_err().to_string();
    assert!(
        e.contains("`depth`") && e.contains("`thickness`") && e.contains("`name`"),
        "{e}"
    );
    let e = read_polygons(&p, Some("name")).unwrap_err().to_string();
    assert!(e.contains("not a number") && e.contains("feature 0"), "{e}");

    // Attribute asked for but the .dbf is gone.
    std::fs::remove_file(dir.path().join("rel.dbf")).unwrap();
    let e = read_polygons(&p, Some("thickness"))
        .unwrap_err()
        .to_string();
    assert!(e.contains(".dbf"), "{e}");
    assert_eq!(read_polygons(&p, None).unwrap().polygons.len(), 3);
}

#[test]
fn geojson_polygon_with_hole_property_and_crs() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "rel.geojson",
        r#"{"type":"FeatureCollection",
            "crs":{"type":"name","properties":{"name":"urn:ogc:def:crs:EPSG::31287"}},
            "features":[{"type":"Feature","properties":{"thickness":1.25},
              "geometry":{"type":"Polygon","coordinates":[
                 [[0,0],[10,0],[10,10],[0,10],[0,0]],
                 [[2,2],[2,4],[4,4],[4,2],[2,2]]]}},
              {"type":"Feature","properties":{"thickness":"0.5"},
              "geometry":{"type":"MultiPolygon","coordinates":[
                 [[[20,0],[21,0],[21,1],[20,0]]],
                 [[[30,0],[31,0],[31,1],[30,0]]]]}}]}"#,
    );
    let layer = read_polygons(&p, Some("thickness")).unwrap();
    assert_eq!(layer.polygons.len(), 3);
    assert_eq!(layer.values, vec![Some(1.25), Some(0.5), Some(0.5)]);
    let poly = &layer.polygons[0];
    assert_eq!(poly.rings.len(), 2);
    assert_eq!(poly.rings[0].len(), 4, "closing point dropped");
    assert!((poly.area() - 96.0).abs() < 1e-9);
    assert!(!poly.contains(3.0, 3.0) && poly.contains(7.0, 7.0));
    let wkt = layer.crs_wkt.unwrap();
    assert_eq!(epsg_of(&wkt), Some(31287));
    assert!(crs_equivalent(&wkt, ESRI_31287));

    // Written and read back, with the original WKT kept.
    let out = dir.path().join("o/rel_out.geojson");
    write_polygons_geojson(&out, &layer.polygons, Some(ESRI_31287)).unwrap();
    let back = read_polygons(&out, None).unwrap();
    assert_eq!(back.polygons, layer.polygons);
    assert_eq!(back.crs_wkt.as_deref(), Some(ESRI_31287));
    let _: Vec<Polygon> = back.polygons;
}

#[test]
fn crs_comparisons() {
    let gdal = granava::io::crs::wkt_for_epsg(31287);
    assert!(crs_equivalent(ESRI_31287, &gdal));
    assert!(!crs_equivalent(
        ESRI_31287,
        &granava::io::crs::wkt_for_epsg(4326)
    ));
    assert_eq!(epsg_of(ESRI_31287), Some(31287));
}

/// The real avalanche test case, when present in the repository.
#[test]
fn reads_avakot_case() {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/avaKot");
    if !base.join("avaKot.asc").exists() {
        eprintln!("data/avaKot not present; skipped");
        return;
    }
    let t = std::time::Instant::now();
    let dem = read_dem(&base.join("avaKot.asc")).unwrap();
    eprintln!("avaKot.asc read in {:?}", t.elapsed());
    assert_eq!((dem.geom.ncols, dem.geom.nrows), (439, 517));
    let dem_crs = dem.geom.crs_wkt.clone();
    let rel = read_polygons(&base.join("REL/relKot.shp"), Some("thickness")).unwrap();
    assert!(!rel.polygons.is_empty());
    assert!(rel.values.iter().all(|v| v.is_some()), "{:?}", rel.values);
    let (lines, lcrs) = read_lines(&base.join("LINES/path_aimec.shp")).unwrap();
    assert!(!lines.is_empty() && lines[0].length() > 100.0);
    if let (Some(a), Some(b)) = (&dem_crs, &lcrs) {
        assert!(crs_equivalent(a, b));
    }
    assert_eq!(epsg_of(rel.crs_wkt.as_deref().unwrap()), Some(31287));
    let ent = read_polygons(&base.join("ENT/entKot.shp"), None).unwrap();
    assert!(!ent.polygons.is_empty());
    let _ = io::NODATA_OUT;
}

/// A fake file system root for [`io::budget::cgroup_limit`]: `proc/self/cgroup`,
/// `proc/self/mountinfo` and limit files (path under the root, contents).
fn fake_root(cgroup: &str, mountinfo: &str, files: &[(&str, &str)]) -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(d.path().join("proc/self")).unwrap();
    write(&d.path().join("proc/self"), "cgroup", cgroup);
    write(&d.path().join("proc/self"), "mountinfo", mountinfo);
    for (p, body) in files {
        let f = d.path().join(p);
        std::fs::create_dir_all(f.parent().unwrap()).unwrap();
        std::fs::write(f, body).unwrap();
    }
    d
}

/// #38 item 8: the budget follows the cgroup's memory limit (SLURM's `--mem`, a container's),
/// v2 `memory.max` and v1 `memory.limit_in_bytes`, the tightest of the cgroup and its
/// ancestors; "max" and v1's huge "unlimited" are no limit.
#[test]
fn memory_budget_from_the_cgroup_limit() {
    let mib300 = (300u64 << 20).to_string();
    let v2_mounts = "30 23 0:26 / /sys/fs/cgroup rw,nosuid - cgroup2 cgroup2 rw\n";
    // v2, SLURM's layout: the job's cgroup sets the limit, the step below it does not.
    let d = fake_root(
        "0::/system.slice/slurmstepd.scope/job_7/step_batch\n",
        v2_mounts,
        &[
            ("sys/fs/cgroup/system.slice/memory.max", "max\n"),
            (
                "sys/fs/cgroup/system.slice/slurmstepd.scope/job_7/memory.max",
                &mib300,
            ),
            (
                "sys/fs/cgroup/system.slice/slurmstepd.scope/job_7/step_batch/memory.max",
                "max\n",
            ),
        ],
    );
    let l = io::budget::cgroup_limit(d.path()).expect("v2: the job's limit is found");
    assert_eq!(l.bytes, 300 << 20, "v2");
    assert!(
        l.file.ends_with("job_7/memory.max"),
        "v2: {}",
        l.file.display()
    );
    // v1 (hybrid hierarchy, memory among other controllers); a container whose mount root is
    // its own cgroup.
    let d = fake_root(
        "5:cpu,cpuacct:/\n4:memory:/docker/abc\n0::/\n",
        "33 32 0:30 /docker/abc /sys/fs/cgroup/memory rw - cgroup cgroup rw,memory\n42 32 0:39 / /sys/fs/cgroup/unified rw - cgroup2 cgroup2 rw\n",
        &[("sys/fs/cgroup/memory/memory.limit_in_bytes", &mib300)],
    );
    let l = io::budget::cgroup_limit(d.path()).expect("v1: the container's limit is found");
    assert_eq!(l.bytes, 300 << 20, "v1");
    // No limit anywhere: none.
    let d = fake_root(
        "4:memory:/\n",
        "33 32 0:30 / /sys/fs/cgroup/memory rw - cgroup cgroup rw,memory\n",
        &[(
            "sys/fs/cgroup/memory/memory.limit_in_bytes",
            "9223372036854771712\n",
        )],
    );
    assert_eq!(io::budget::cgroup_limit(d.path()), None, "v1 unlimited");
    let d = fake_root(
        "0::/a\n",
        v2_mounts,
        &[("sys/fs/cgroup/a/memory.max", "max\n")],
    );
    assert_eq!(io::budget::cgroup_limit(d.path()), None, "v2 max");
}

/// #38 item 8: a `GRANAVA_MEMORY_MIB` that is not a positive whole number of MiB is refused
/// before any work, naming the variable and the fix (it used to be ignored without a word);
/// a good one is taken.
#[test]
fn memory_budget_variable_is_parsed_strictly() {
    let d = tempfile::tempdir().unwrap();
    let scene = write(d.path(), "plane.toml", common::PLANE_SCENE);
    for bad in ["1.5", "lots", "-5", "0", "4096MB"] {
        let out = d.path().join(format!("out-{bad}"));
        let o = common::granava()
            .args(["-q", "run"])
            .arg(&scene)
            .arg("--out")
            .arg(&out)
            .env("GRANAVA_MEMORY_MIB", bad)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success(),
            "GRANAVA_MEMORY_MIB={bad} was accepted:\n{err}"
        );
        assert!(
            err.contains(&format!("GRANAVA_MEMORY_MIB={bad}"))
                && err.contains("whole number of MiB"),
            "GRANAVA_MEMORY_MIB={bad}: the message names neither the variable nor the fix:\n{err}"
        );
        assert!(
            !out.join("summary.json").exists(),
            "GRANAVA_MEMORY_MIB={bad}: it ran"
        );
    }
    let o = common::granava()
        .args(["-q", "run"])
        .arg(&scene)
        .arg("--out")
        .arg(d.path().join("out-ok"))
        .env("GRANAVA_MEMORY_MIB", " 4096 ")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// #38 item 14: a truncated `.dbf` showed dbase's Rust Debug text (`Error { kind: … }`); it is
/// a truncated file, named, with the fix.
#[test]
fn a_truncated_dbf_is_named_as_truncated() {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/avaKot/REL");
    let dir = tempfile::tempdir().unwrap();
    for ext in ["shp", "shx", "dbf", "prj"] {
        std::fs::copy(
            src.join(format!("relKot.{ext}")),
            dir.path().join(format!("relKot.{ext}")),
        )
        .unwrap();
    }
    let dbf = dir.path().join("relKot.dbf");
    let full = std::fs::read(&dbf).unwrap();
    for keep in [10, 100, full.len() - 5] {
        std::fs::write(&dbf, &full[..keep]).unwrap();
        let e = read_polygons(&dir.path().join("relKot.shp"), Some("thickness"))
            .expect_err("a truncated .dbf is read")
            .to_string();
        assert!(
            e.contains("relKot.dbf")
                && e.contains("truncated")
                && e.contains("export it again")
                && !e.contains("Error {"),
            "{keep} bytes kept: {e}"
        );
    }
}
