//! #37 item 3: what granava writes opens in GDAL and QGIS as it is. Every kind of GeoJSON it
//! writes (a run's affected outline, a site's affected and deposit outlines, from a run or a
//! raster, an ensemble's probability contours) holds valid OGC polygons; every raster has its
//! QGIS style and every outline file its outline-only style; and, where GDAL is installed
//! (`.ci/run` installs Debian's gdal-bin), `gdalinfo -json` and `ogrinfo` read each output
//! with the DEM's CRS as EPSG:31287, its grid, its nodata, its band's description and unit, and
//! find no invalid geometry.

use crate::common;
use common::{granava, root};

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use geo::Validation;

/// The outputs of the bundled avaKot path, made once for every test here: a run in GeoTIFF
/// and one in ESRI ASCII, a site observed from the run and one from its pressure raster, and a
/// small ensemble.
struct Outputs {
    _dir: tempfile::TempDir,
    run: PathBuf,
    run_ascii: PathBuf,
    site: PathBuf,
    site_raster: PathBuf,
    hazard: PathBuf,
}

fn ok(args: &[&std::ffi::OsStr]) {
    let o = granava().args(args).output().unwrap();
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn outputs() -> &'static Outputs {
    static OUT: OnceLock<Outputs> = OnceLock::new();
    OUT.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let scene = root().join("configs/avakot.toml");
        let (run, run_ascii) = (d.join("run"), d.join("run-ascii"));
        let (site, site_raster, hazard) = (d.join("site"), d.join("site-raster"), d.join("hz"));
        let s = |p: &Path| p.as_os_str().to_owned();
        ok(&[
            "-q".as_ref(),
            "run".as_ref(),
            &s(&scene),
            "--out".as_ref(),
            &s(&run),
        ]);
        ok(&[
            "-q".as_ref(),
            "run".as_ref(),
            &s(&scene),
            "--out".as_ref(),
            &s(&run_ascii),
            "--format".as_ref(),
            "ascii".as_ref(),
        ]);
        ok(&[
            "-q".as_ref(),
            "observe".as_ref(),
            &s(&scene),
            "--out".as_ref(),
            &s(&site),
        ]);
        ok(&[
            "-q".as_ref(),
            "observe".as_ref(),
            &s(&scene),
            "--from-raster".as_ref(),
            &s(&run.join("peak_pressure_kpa.tif")),
            "--threshold".as_ref(),
            "1.0".as_ref(),
            "--out".as_ref(),
            &s(&site_raster),
        ]);
        let ens = d.join("ens.toml");
        std::fs::write(
            &ens,
            format!(
                "scene = {:?}\nmembers = 4\nseed = 3\n\
                 [[input]]\nname = \"friction.mu\"\ndist = {{ dist = \"uniform\", min = 0.14, max = 0.2 }}\n\
                 [[threshold]]\nfield = \"peak_pressure_kpa\"\nvalues = [1.0, 30.0]\n\
                 [[percentile]]\nfield = \"peak_depth_m\"\nvalues = [50]\n",
                scene.to_str().unwrap()
            ),
        )
        .unwrap();
        ok(&[
            "-q".as_ref(),
            "hazard".as_ref(),
            &s(&ens),
            "--out".as_ref(),
            &s(&hazard),
        ]);
        Outputs {
            _dir: dir,
            run,
            run_ascii,
            site,
            site_raster,
            hazard,
        }
    })
}

/// The files of `dir` ending in `ext`, sorted.
fn with_ext(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(ext))
        .collect();
    v.sort();
    v
}

fn ring(r: &serde_json::Value) -> geo::LineString<f64> {
    geo::LineString::from(
        r.as_array()
            .unwrap()
            .iter()
            .map(|p| geo::coord! { x: p[0].as_f64().unwrap(), y: p[1].as_f64().unwrap() })
            .collect::<Vec<_>>(),
    )
}

/// Every polygon of a GeoJSON file granava wrote, grouped by the value of `property` (one
/// group without it), must be valid, and each group valid as one multipolygon (no overlaps).
fn assert_valid_geojson(path: &Path, property: Option<&str>) -> usize {
    let fc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(
        fc["crs"]["properties"]["name"].as_str(),
        Some("urn:ogc:def:crs:EPSG::31287"),
        "{}",
        path.display()
    );
    let mut groups: std::collections::BTreeMap<String, Vec<geo::Polygon<f64>>> = Default::default();
    let features = fc["features"].as_array().unwrap();
    for f in features {
        assert_eq!(f["geometry"]["type"], "Polygon");
        let rings = f["geometry"]["coordinates"].as_array().unwrap();
        let poly = geo::Polygon::new(ring(&rings[0]), rings[1..].iter().map(ring).collect());
        assert!(
            poly.is_valid(),
            "{}: {:?}",
            path.display(),
            poly.validation_errors()
        );
        let key = property.map_or(String::new(), |p| f["properties"][p].to_string());
        groups.entry(key).or_default().push(poly);
    }
    for (k, polys) in groups {
        let mp = geo::MultiPolygon(polys);
        assert!(
            mp.is_valid(),
            "{} {k}: {:?}",
            path.display(),
            mp.validation_errors()
        );
    }
    features.len()
}

#[test]
fn every_kind_of_geojson_output_holds_valid_polygons() {
    let o = outputs();
    let mut checked = Vec::new();
    for p in [
        o.run.join("affected.geojson"),
        o.run_ascii.join("affected.geojson"),
        o.site.join("affected.geojson"),
        o.site.join("deposit.geojson"),
        o.site_raster.join("affected.geojson"),
    ] {
        assert!(assert_valid_geojson(&p, None) > 0, "{}: empty", p.display());
        checked.push(p);
    }
    let contours = with_ext(&o.hazard, "_contours.geojson");
    assert_eq!(contours.len(), 2, "{contours:?}");
    for p in contours {
        assert!(assert_valid_geojson(&p, Some("probability")) > 0);
        checked.push(p);
    }
    // Every GeoJSON the commands wrote was checked.
    for dir in [&o.run, &o.run_ascii, &o.site, &o.site_raster, &o.hazard] {
        for p in with_ext(dir, ".geojson") {
            assert!(checked.contains(&p), "not checked: {}", p.display());
        }
    }
}

#[test]
fn every_raster_and_outline_has_its_qgis_style() {
    let o = outputs();
    for dir in [&o.run, &o.run_ascii, &o.hazard] {
        for ext in [".tif", ".asc", "_contours.geojson"] {
            for p in with_ext(dir, ext) {
                let stem = p.file_name().unwrap().to_string_lossy().replace(ext, "");
                let stem = stem.trim_end_matches("_contours");
                let qml = if ext == "_contours.geojson" {
                    dir.join(format!("{stem}_contours.qml"))
                } else {
                    dir.join(format!("{stem}.qml"))
                };
                let text = std::fs::read_to_string(&qml)
                    .unwrap_or_else(|_| panic!("no style {} for {}", qml.display(), p.display()));
                if ext == "_contours.geojson" {
                    // Outlines only: every symbol without a brush, one category per level.
                    assert_eq!(text.matches("<category ").count(), 4, "{text}");
                    assert_eq!(
                        text.matches("<prop k=\"style\" v=\"no\"/>").count(),
                        4,
                        "{text}"
                    );
                } else {
                    assert!(text.contains("singlebandpseudocolor"), "{}", qml.display());
                }
            }
        }
    }
    let affected = std::fs::read_to_string(o.run.join("affected.qml")).unwrap();
    assert!(affected.contains("singleSymbol") && affected.contains("v=\"no\""));
}

/// `cmd args…`'s stdout, or None when `cmd` is not installed.
fn tool(cmd: &str, args: &[&str]) -> Option<String> {
    let o = Command::new(cmd).args(args).output().ok()?;
    assert!(
        o.status.success(),
        "{cmd} {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("ERROR"), "{cmd} {args:?}: {err}");
    Some(String::from_utf8_lossy(&o.stdout).into_owned())
}

fn skipped(what: &str) {
    eprintln!("SKIPPED: {what} not installed (`.ci/run` installs Debian's gdal-bin)");
}

#[test]
fn gdal_reads_every_raster_with_its_crs_grid_nodata_and_band() {
    let o = outputs();
    let dem = granava::io::read_raster(&root().join("data/avaKot/avaKot.asc")).unwrap();
    let g = &dem.geom;
    let mut rasters = with_ext(&o.run, ".tif");
    rasters.extend(with_ext(&o.hazard, ".tif"));
    rasters.extend(with_ext(&o.run_ascii, ".asc"));
    assert!(rasters.len() > 15, "{rasters:?}");
    for p in &rasters {
        let name = p.to_string_lossy().into_owned();
        let Some(out) = tool("gdalinfo", &["-json", &name]) else {
            return skipped("gdalinfo");
        };
        let j: serde_json::Value = serde_json::from_str(&out).unwrap();
        let wkt = j["coordinateSystem"]["wkt"].as_str().unwrap_or_default();
        assert!(
            wkt.trim_end().ends_with("ID[\"EPSG\",31287]]"),
            "{name}: the CRS is not EPSG:31287 (a custom CRS in QGIS): {wkt}"
        );
        assert_eq!(j["size"], serde_json::json!([g.ncols, g.nrows]), "{name}");
        let t: Vec<f64> = j["geoTransform"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let want = [g.x_min, g.cell, 0.0, g.y_max(), 0.0, -g.cell];
        assert!(
            t.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6),
            "{name}: {t:?} vs {want:?}"
        );
        let band = &j["bands"][0];
        assert_eq!(band["noDataValue"].as_f64(), Some(-9999.0), "{name}");
        if name.ends_with(".tif") {
            let d = band["description"].as_str().unwrap_or_default();
            let u = band["unit"].as_str().unwrap_or_default();
            assert!(d.len() > 10 && !u.is_empty(), "{name}: band `{d}` in `{u}`");
            assert!(
                !Path::new(&format!("{name}.aux.xml")).exists(),
                "{name}: a sidecar that would override the GeoKeys"
            );
        }
    }
    // Probabilities are fractions of the members in the raster and its band.
    let p = o.hazard.join("prob_peak_pressure_kpa_gt_1.tif");
    let j: serde_json::Value =
        serde_json::from_str(&tool("gdalinfo", &["-json", p.to_str().unwrap()]).unwrap()).unwrap();
    assert_eq!(j["bands"][0]["unit"], "1");
    let r = granava::io::read_raster(&p).unwrap();
    let max = r
        .data
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    assert!(max > 0.0 && max <= 1.0, "{max}");
}

#[test]
fn ogr_reads_every_outline_with_its_crs_and_finds_it_valid() {
    let o = outputs();
    let mut files = vec![
        o.run.join("affected.geojson"),
        o.site.join("affected.geojson"),
        o.site.join("deposit.geojson"),
        o.site_raster.join("affected.geojson"),
    ];
    files.extend(with_ext(&o.hazard, "_contours.geojson"));
    for p in &files {
        let name = p.to_string_lossy().into_owned();
        let layer = p.file_stem().unwrap().to_string_lossy().into_owned();
        let Some(info) = tool("ogrinfo", &["-ro", "-so", "-al", &name]) else {
            return skipped("ogrinfo");
        };
        assert!(
            info.contains("ID[\"EPSG\",31287]]"),
            "{name}: layer CRS not EPSG:31287:\n{info}"
        );
        let sql = format!(
            "SELECT COUNT(*) AS features, SUM(ST_IsValid(geometry)) AS valid FROM \"{layer}\""
        );
        let out = tool(
            "ogrinfo",
            &["-ro", "-q", "-dialect", "sqlite", "-sql", &sql, &name],
        )
        .unwrap();
        let count = |key: &str| -> i64 {
            out.lines()
                .find_map(|l| l.trim().strip_prefix(&format!("{key} (Integer) = ")))
                .and_then(|v| v.trim().parse().ok())
                .unwrap_or_else(|| panic!("{name}: no `{key}` in\n{out}"))
        };
        assert!(count("features") > 0, "{name}");
        assert_eq!(
            count("valid"),
            count("features"),
            "{name}: GEOS finds invalid polygons"
        );
    }
}
