//! What practitioners exchange with GIS: a run's affected outline, an ensemble's probability
//! contours and QGIS styles, sites from a footprint raster (`affected_raster`, `granava
//! observe --from-raster`) and AvaFrame avalanche directories (`granava import avaframe`).

use crate::common;
use common::{granava, root};

use std::path::Path;

use granava::io::{read_polygons, read_raster};
use granava::site::Site;
use granava::terrain::{Raster, rasterize};

fn run_ok(args: &[&std::ffi::OsStr]) -> String {
    let o = granava().args(args).output().unwrap();
    assert!(
        o.status.success(),
        "{:?}: {}",
        args,
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn os(s: &str) -> &std::ffi::OsStr {
    s.as_ref()
}

/// The cells of `r` above `thr` (NaN is not above).
fn above(r: &Raster<f64>, thr: f64) -> Vec<bool> {
    r.data.iter().map(|v| *v > thr).collect()
}

/// A run of the inclined plane (10 m cells, a few hundred steps) into `dir`.
fn plane_run(dir: &Path) {
    run_ok(&[
        os("-q"),
        os("run"),
        root().join("configs/inclined-plane.toml").as_os_str(),
        os("--out"),
        dir.as_os_str(),
    ]);
}

#[test]
fn a_run_writes_its_affected_outline_cell_for_cell() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("run");
    plane_run(&out);
    let ppr = read_raster(&out.join("peak_pressure_kpa.tif")).unwrap();
    let layer = read_polygons(&out.join("affected.geojson"), None).unwrap();
    assert!(!layer.polygons.is_empty());
    // The outline is traced on cell edges: rasterised back, it is the 1 kPa mask exactly.
    assert_eq!(rasterize(&ppr.geom, &layer.polygons), above(&ppr, 1.0));
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap();
    assert!(
        summary.contains("\"affected.geojson\""),
        "listed in summary.json"
    );
}

#[test]
fn an_ensemble_writes_probability_contours_and_qgis_styles() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("hz");
    run_ok(&[
        os("-q"),
        os("hazard"),
        root().join("configs/hazard-test.toml").as_os_str(),
        os("--out"),
        out.as_os_str(),
    ]);
    let stem = "prob_peak_pressure_kpa_gt_1";
    let p = read_raster(&out.join(format!("{stem}.tif"))).unwrap();
    let text = std::fs::read_to_string(out.join(format!("{stem}_contours.geojson"))).unwrap();
    let fc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let features = fc["features"].as_array().unwrap();
    let mut seen = Vec::new();
    for level in [0.01, 0.1, 0.5, 0.9] {
        // Each level's polygons, rasterised, are exactly the cells with p ≥ level.
        let polys: Vec<_> = features
            .iter()
            .filter(|f| f["properties"]["probability"].as_f64() == Some(level))
            .map(|f| {
                let rings = f["geometry"]["coordinates"].as_array().unwrap();
                granava::terrain::Polygon {
                    rings: rings
                        .iter()
                        .map(|r| {
                            r.as_array()
                                .unwrap()
                                .iter()
                                .map(|pt| (pt[0].as_f64().unwrap(), pt[1].as_f64().unwrap()))
                                .collect()
                        })
                        .collect(),
                }
            })
            .collect();
        let want: Vec<bool> = p.data.iter().map(|v| *v >= level).collect();
        assert_eq!(rasterize(&p.geom, &polys), want, "level {level}");
        if want.iter().any(|w| *w) {
            seen.push(level);
        }
    }
    assert!(seen.len() >= 2, "levels reached: {seen:?}");
    let qml = std::fs::read_to_string(out.join(format!("{stem}.qml"))).unwrap();
    assert!(
        qml.contains("singlebandpseudocolor") && qml.contains("colorRampType=\"INTERPOLATED\"")
    );
    // The PNG's nine colour stops, from p = 0 (transparent) to p = 1.
    assert_eq!(qml.matches("<item ").count(), 9, "{qml}");
    assert!(
        qml.contains("value=\"0\"") && qml.contains("value=\"1\""),
        "{qml}"
    );
    assert!(qml.contains("<pixelListEntry min=\"0\" max=\"0\" percentTransparent=\"100\"/>"));
}

/// A site whose affected area is another run's peak-pressure raster, at 1 kPa, sees the same
/// affected cells as that run; `observe --from-raster` writes such a site as an outline.
#[test]
fn a_site_takes_its_affected_area_from_a_raster() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    plane_run(&run);
    let ppr_path = run.join("peak_pressure_kpa.tif");
    let ppr = read_raster(&ppr_path).unwrap();
    let scene = root().join("configs/inclined-plane.toml");
    let site_path = d.path().join("site.toml");
    let write = |body: &str| {
        std::fs::write(
            &site_path,
            format!(
                "name = \"raster\"\nscene = {:?}\n{body}",
                scene.to_str().unwrap()
            ),
        )
        .unwrap();
    };
    write(&format!(
        "affected_raster = {:?}\naffected_threshold = 1.0\n",
        ppr_path.to_str().unwrap()
    ));
    let site = Site::load(&site_path).unwrap();
    assert_eq!(site.affected_mask().unwrap(), above(&ppr, 1.0));

    // The same through `granava observe --from-raster`, with the runout point of the mask.
    let obs = d.path().join("obs");
    run_ok(&[
        os("-q"),
        os("observe"),
        scene.as_os_str(),
        os("--from-raster"),
        ppr_path.as_os_str(),
        os("--threshold"),
        os("1.0"),
        os("--out"),
        obs.as_os_str(),
    ]);
    let s2 = Site::load(&obs.join("site.toml")).unwrap();
    assert_eq!(s2.affected_mask().unwrap(), above(&ppr, 1.0));
    assert_eq!(s2.runout_points.len(), 1);
    assert_eq!(s2.affected_by.threshold, 1.0);

    // Bad input, each named.
    let ppr_s = ppr_path.to_str().unwrap();
    for (body, want) in [
        (
            "affected_threshold = 1.0\n".to_string(),
            "without `affected_raster`",
        ),
        (
            format!("affected_raster = {ppr_s:?}\n"),
            "needs `affected_threshold`",
        ),
        (
            format!("affected_raster = {ppr_s:?}\naffected_threshold = 1e9\n"),
            "no cell of",
        ),
        (
            format!(
                "affected = {:?}\naffected_raster = {ppr_s:?}\naffected_threshold = 1.0\n",
                obs.join("affected.geojson").to_str().unwrap()
            ),
            "not both",
        ),
    ] {
        write(&body);
        let e = match Site::load(&site_path) {
            Ok(_) => panic!("{want}: accepted"),
            Err(e) => e.to_string(),
        };
        assert!(e.contains("site.toml") && e.contains(want), "{want}: {e}");
    }
}

/// Lays `data/avaKot` out as AvaFrame keeps an avalanche directory, with `releases` release
/// files (copies of relKot), and returns the directory.
fn avaframe_dir(root_dir: &Path, releases: &[&str]) -> std::path::PathBuf {
    let ava = root_dir.join("avaKot");
    let inputs = ava.join("Inputs");
    let data = root().join("data/avaKot");
    for sub in ["REL", "ENT", "RES", "DAM", "LINES"] {
        std::fs::create_dir_all(inputs.join(sub)).unwrap();
    }
    for f in ["avaKot.asc", "avaKot.prj"] {
        std::fs::copy(data.join(f), inputs.join(f)).unwrap();
    }
    for ext in ["shp", "shx", "dbf", "prj", "cpg"] {
        for name in releases {
            std::fs::copy(
                data.join(format!("REL/relKot.{ext}")),
                inputs.join(format!("REL/{name}.{ext}")),
            )
            .unwrap();
        }
        std::fs::copy(
            data.join(format!("ENT/entKot.{ext}")),
            inputs.join(format!("ENT/entKot.{ext}")),
        )
        .unwrap();
        std::fs::copy(
            data.join(format!("RES/resistance.{ext}")),
            inputs.join(format!("RES/resistance.{ext}")),
        )
        .unwrap();
        std::fs::copy(
            data.join(format!("DAM/dam.{ext}")),
            inputs.join(format!("DAM/dam.{ext}")),
        )
        .unwrap();
        for l in ["path_aimec", "pathAB"] {
            std::fs::copy(
                data.join(format!("LINES/{l}.{ext}")),
                inputs.join(format!("LINES/{l}.{ext}")),
            )
            .unwrap();
        }
    }
    ava
}

/// AvaFrame's samosATAuto rule with its default volume classes (`checkCfg.py`).
fn sf_variant(volume_m3: f64) -> granava::physics::SamosatVariant {
    use granava::physics::SamosatVariant::*;
    if volume_m3 < 25_000.0 {
        Small
    } else if volume_m3 < 60_000.0 {
        Medium
    } else {
        Standard
    }
}

#[test]
fn an_avaframe_directory_becomes_scenes_granava_resolves() {
    let d = tempfile::tempdir().unwrap();
    let ava = avaframe_dir(d.path(), &["relKot"]);
    let out = d.path().join("scenes/avakot.toml");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    let stdout = run_ok(&[
        os("import"),
        os("avaframe"),
        ava.as_os_str(),
        os("--out"),
        out.as_os_str(),
    ]);
    assert!(stdout.contains("scene written"), "{stdout}");
    let text = std::fs::read_to_string(&out).unwrap();
    // Paths relative to the scene; AvaFrame's thickness attributes; its AIMEC path as thalweg.
    assert!(
        text.contains("dem = \"../avaKot/Inputs/avaKot.asc\""),
        "{text}"
    );
    assert!(
        text.contains("thickness_attribute = \"thickness\""),
        "{text}"
    );
    assert!(text.contains("depth_attribute = \"thickness\""), "{text}");
    assert!(text.contains("path_aimec.shp"), "{text}");
    // AvaFrame's default friction, samosATAuto, with com1DFACfg.ini's values (not a stand-in).
    for line in [
        "law = \"samosat\"",
        "variant = \"auto\"",
        "mu = 0.155",
        "rs0 = 0.222",
        "kappa = 0.43",
        "r_m = 0.05",
        "b = 4.13",
        "vol_class_small_m3 = 25000.0",
        "vol_class_medium_m3 = 60000.0",
        "[friction.small]",
        "mu = 0.22",
        "[friction.medium]",
        "mu = 0.17",
    ] {
        assert!(text.contains(line), "{line}: {text}");
    }
    assert!(!text.contains("voellmy"), "{text}");
    let (sf, sc) = granava::config::load_scene(&out, &[]).unwrap();
    assert!(sc.thalweg.is_some());
    // The release decides the calibration: avaKot's relKot is chosen as AvaFrame would.
    let granava::physics::Friction::Samosat(s) = &sc.friction else {
        panic!("{:?}", sc.friction)
    };
    let choice = s.choice.expect("chosen at resolution");
    assert!(choice.auto);
    assert_eq!(choice.variant, sf_variant(choice.release_volume_m3));
    // The same release volume as the bundled scene (1 m on relKot).
    let (_, bundled) =
        granava::config::load_scene(&root().join("configs/avakot.toml"), &[]).unwrap();
    let vol = |s: &granava::scene::Scene| s.release_depth.iter().sum::<f64>();
    assert!((vol(&sc) - vol(&bundled)).abs() < 1e-9 * vol(&bundled));
    assert!(sf.erodible.is_some());
    assert!(sc.resistance.is_some(), "the forest is in the scene");
    // A second import does not overwrite without --force.
    let o = granava()
        .args([
            os("import"),
            os("avaframe"),
            ava.as_os_str(),
            os("--out"),
            out.as_os_str(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));

    // Two release files: one scene each, named after them.
    let d2 = tempfile::tempdir().unwrap();
    let ava2 = avaframe_dir(d2.path(), &["relA", "relB"]);
    let out2 = d2.path().join("kot.toml");
    run_ok(&[
        os("import"),
        os("avaframe"),
        ava2.as_os_str(),
        os("--out"),
        out2.as_os_str(),
    ]);
    for s in ["kot_relA.toml", "kot_relB.toml"] {
        granava::config::load_scene(&d2.path().join(s), &[]).unwrap();
    }

    // Not an AvaFrame directory, or one without a DEM: named.
    let e = granava()
        .args([
            os("import"),
            os("avaframe"),
            d2.path().as_os_str(),
            os("--out"),
            out2.as_os_str(),
        ])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&e.stderr).contains("no `Inputs/` folder"));
    std::fs::remove_file(ava2.join("Inputs/avaKot.asc")).unwrap();
    let e = granava()
        .args([
            os("import"),
            os("avaframe"),
            ava2.as_os_str(),
            os("--out"),
            out2.as_os_str(),
            os("--force"),
        ])
        .output()
        .unwrap();
    let msg = String::from_utf8_lossy(&e.stderr);
    assert!(msg.contains("holds no DEM"), "{msg}");
}

/// #38 item 4: a DEM's CRS must measure in metres. A `.prj` in US survey feet or
/// international feet, or a geographic one (degrees), is refused at load with the fix
/// (reproject), not run with feet or degrees taken for metres; a `.prj` that is not a CRS is
/// refused (it used to be copied into every output); a metric `.prj` runs and is carried on.
#[test]
fn a_dem_crs_not_in_metres_or_unreadable_is_refused() {
    const LAMBERT: &str = r#"PROJCS["MGI_Austria_Lambert",GEOGCS["GCS_MGI",DATUM["D_MGI",SPHEROID["Bessel_1841",6377397.155,299.1528128]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]],PROJECTION["Lambert_Conformal_Conic"],PARAMETER["False_Easting",400000.0],PARAMETER["False_Northing",400000.0],PARAMETER["Central_Meridian",13.3333333333333],PARAMETER["Standard_Parallel_1",49.0],PARAMETER["Standard_Parallel_2",46.0],PARAMETER["Latitude_Of_Origin",47.5],UNIT["Meter",1.0]]"#;
    const NY_FTUS: &str = r#"PROJCS["NAD83 / New York Long Island (ftUS)",GEOGCS["NAD83",DATUM["North_American_Datum_1983",SPHEROID["GRS 1980",6378137,298.257222101]],PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],PROJECTION["Lambert_Conformal_Conic_2SP"],PARAMETER["standard_parallel_1",41.0333333333333],PARAMETER["standard_parallel_2",40.6666666666667],PARAMETER["latitude_of_origin",40.1666666666667],PARAMETER["central_meridian",-74],PARAMETER["false_easting",984250],PARAMETER["false_northing",0],UNIT["US survey foot",0.304800609601219,AUTHORITY["EPSG","9003"]],AXIS["Easting",EAST],AXIS["Northing",NORTH]]"#;
    const WGS84: &str = r#"GEOGCS["GCS_WGS_1984",DATUM["D_WGS_1984",SPHEROID["WGS_1984",6378137.0,298.257223563]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]]"#;
    // A 35° plane, 5 m cells, falling towards +x; a release near the top.
    let (nc, nr, cell) = (30usize, 12usize, 5.0);
    let mut dem = format!(
        "ncols {nc}\nnrows {nr}\nxllcorner 0\nyllcorner 0\ncellsize {cell}\nNODATA_value -9999\n"
    );
    for _ in 0..nr {
        let row: Vec<String> = (0..nc)
            .map(|i| {
                format!(
                    "{:.3}",
                    200.0 - (i as f64 + 0.5) * cell * 35f64.to_radians().tan()
                )
            })
            .collect();
        dem += &(row.join(" ") + "\n");
    }
    let scene = "[terrain]\ndem = \"dem.asc\"\n\n[release]\npolygon = [[10.0, 15.0], [30.0, 15.0], [30.0, 45.0], [10.0, 45.0]]\nthickness_m = 1.0\n\n[friction]\nlaw = \"voellmy\"\nmu = 0.3\nxi = 800.0\n\n[numerics]\nt_end_s = 5.0\n";
    let cases: [(&str, &str, &[&str]); 5] = [
        (
            "US survey feet",
            NY_FTUS,
            &["US survey foot", "1200/3937", "metres", "reproject"],
        ),
        (
            "international feet",
            &NY_FTUS.replace("US survey foot\",0.304800609601219", "foot\",0.3048"),
            &["international foot", "reproject"],
        ),
        (
            "geographic WGS 84",
            WGS84,
            &["geographic", "degrees", "reproject"],
        ),
        (
            "not a CRS",
            "this is not a projection file",
            &["dem.prj", "not WKT", "delete it"],
        ),
        ("metric Lambert", LAMBERT, &[]),
    ];
    for (case, prj, wanted) in cases {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("dem.asc"), &dem).unwrap();
        std::fs::write(d.path().join("dem.prj"), prj).unwrap();
        let sc = d.path().join("scene.toml");
        std::fs::write(&sc, scene).unwrap();
        let out = d.path().join("out");
        let o = granava()
            .args(["-q", "run"])
            .arg(&sc)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        if wanted.is_empty() {
            assert!(o.status.success(), "{case}: {err}");
            let r = read_raster(&out.join("peak_depth_m.tif")).unwrap();
            let wkt = r.geom.crs_wkt.expect("the CRS is carried on");
            assert!(granava::io::crs_equivalent(&wkt, LAMBERT), "{case}: {wkt}");
            continue;
        }
        assert!(!o.status.success(), "{case}: the DEM was accepted:\n{err}");
        assert!(!err.contains("panicked"), "{case}: {err}");
        for w in wanted {
            assert!(err.contains(w), "{case}: the message lacks `{w}`:\n{err}");
        }
        assert!(!out.join("summary.json").exists(), "{case}: it ran");
    }
}

/// A granava polygon as a `geo` one, for its OGC validity check.
fn geo_polygon(p: &granava::terrain::Polygon) -> geo::Polygon<f64> {
    let ring = |r: &Vec<(f64, f64)>| {
        geo::LineString::from(
            r.iter()
                .map(|&(x, y)| geo::coord! { x: x, y: y })
                .collect::<Vec<_>>(),
        )
    };
    geo::Polygon::new(ring(&p.rings[0]), p.rings[1..].iter().map(ring).collect())
}

/// Every GeoJSON polygon granava writes is the outline of a mask of cells: the polygons of any
/// mask must be valid OGC simple features together (rings simple, holes inside their outer
/// ring, polygons meeting at most at points), corner-touching cells included, and give back
/// the mask. #37 item 3: 3 of the 4 contour files of the main job had self-touching rings.
mod traced_outlines {
    use super::geo_polygon;
    use geo::Validation;
    use granava::terrain::{GridGeom, rasterize, trace_mask};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(600))]
        #[test]
        fn are_valid_and_give_back_the_mask(
            nc in 1usize..14,
            nr in 1usize..14,
            density in 0.2f64..0.8,
            bits in proptest::collection::vec(0.0f64..1.0, 196),
        ) {
            let g = GridGeom::new(nc, nr, 1000.0, 2000.0, 5.0);
            let mask: Vec<bool> = bits[..nc * nr].iter().map(|b| *b < density).collect();
            let polys = trace_mask(&g, &mask);
            let mp = geo::MultiPolygon(polys.iter().map(geo_polygon).collect());
            prop_assert!(mp.is_valid(), "{nc}×{nr} {mask:?}: {:?}", mp.validation_errors());
            prop_assert_eq!(rasterize(&g, &polys), mask);
        }
    }

    /// The two patterns that made invalid rings: a pocket of the outside that reaches in
    /// through a corner, and two cells that meet only at a corner.
    #[test]
    fn a_pocket_through_a_corner_is_a_hole_touching_the_outer_ring() {
        // A 3 × 3 block without its centre and its south-west cell (row 0 is the south).
        let g = GridGeom::new(3, 3, 0.0, 0.0, 1.0);
        let mut mask = vec![true; 9];
        mask[0] = false;
        mask[4] = false;
        let polys = trace_mask(&g, &mask);
        assert_eq!(polys.len(), 1, "{polys:?}");
        assert_eq!(polys[0].rings.len(), 2, "the centre is a hole: {polys:?}");
        assert!(geo_polygon(&polys[0]).is_valid());
        let diagonal = trace_mask(
            &GridGeom::new(2, 2, 0.0, 0.0, 1.0),
            &[true, false, false, true],
        );
        assert_eq!(
            diagonal.len(),
            2,
            "two polygons meeting at a point: {diagonal:?}"
        );
        assert!(geo::MultiPolygon(diagonal.iter().map(geo_polygon).collect()).is_valid());
    }
}
