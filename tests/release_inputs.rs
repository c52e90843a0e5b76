//! Release inputs (issue #13): a release thickness raster on any grid, secondary release
//! areas triggered by the flow, and several release scenarios in one scene.

use crate::common;

use std::path::{Path, PathBuf};

use common::{granava, read_csv};
use granava::config::load_scene;
use granava::io::{self, RasterFormat};
use granava::scene::Scene;
use granava::solver::{self, RunOptions};
use granava::terrain::{GridGeom, Raster};

/// The inclined plane of `configs/inclined-plane.toml` (35°, 5 m cells) with a short run,
/// `release` the release table's body, `extra` more sections.
fn plane_scene(dir: &Path, release: &str, extra: &str) -> PathBuf {
    let terrain = r#"[terrain.synthetic]
kind = "inclined_plane"
slope_deg = 35.0
length_m = 400.0
runout_m = 400.0
width_m = 200.0
cell_m = 5.0
transition_radius_m = 200.0"#;
    scene_with(dir, terrain, release, extra)
}

/// A scene in `dir` with the `terrain` section given.
fn scene_with(dir: &Path, terrain: &str, release: &str, extra: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join("scene.toml");
    std::fs::write(
        &p,
        format!(
            r#"name = "plane"
{terrain}

[release]
{release}

[friction]
law = "voellmy"
mu = 0.25
xi = 1000.0

[numerics]
t_end_s = 20.0
{extra}"#
        ),
    )
    .unwrap();
    p
}

/// A GeoJSON polygon layer: one feature per (ring, properties).
fn geojson(path: &Path, feats: &[(&[[f64; 2]], &str)]) {
    let f: Vec<String> = feats
        .iter()
        .map(|(ring, props)| {
            let mut pts: Vec<String> = ring.iter().map(|p| format!("[{}, {}]", p[0], p[1])).collect();
            pts.push(format!("[{}, {}]", ring[0][0], ring[0][1]));
            format!(
                r#"{{"type": "Feature", "properties": {{{props}}}, "geometry": {{"type": "Polygon", "coordinates": [[{}]]}}}}"#,
                pts.join(", ")
            )
        })
        .collect();
    std::fs::write(
        path,
        format!(
            r#"{{"type": "FeatureCollection", "features": [{}]}}"#,
            f.join(", ")
        ),
    )
    .unwrap();
}

fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> [[f64; 2]; 4] {
    [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
}

fn err_of(p: &Path, ov: &[(String, toml::Value)]) -> String {
    match load_scene(p, ov) {
        Ok(_) => panic!("expected an error from {}", p.display()),
        Err(e) => e.to_string(),
    }
}

/// Σ h × cell area of the release (slope-normal thickness times horizontal cell area, m³).
fn release_sum(sc: &Scene) -> f64 {
    sc.release_depth.iter().sum::<f64>() * sc.dem.geom.cell_area()
}

/// A cone of snow, 3 m high and 25 m in radius, centred at (60, 0), on a grid of `cell` m from
/// (x0, y0), NODATA where there is none.
fn pile(x0: f64, y0: f64, cell: f64, n: usize) -> Raster<f64> {
    let g = GridGeom::new(n, n, x0, y0, cell);
    let mut r = Raster::filled(g.clone(), f64::NAN);
    for j in 0..n {
        for i in 0..n {
            let (x, y) = g.center(i, j);
            let d = ((x - 60.0).powi(2) + y * y).sqrt();
            if d < 25.0 {
                r.set(i, j, 3.0 * (1.0 - d / 25.0));
            }
        }
    }
    r
}

fn raster_volume(r: &Raster<f64>) -> f64 {
    r.data.iter().filter(|v| v.is_finite()).sum::<f64>() * r.geom.cell_area()
}

/// A pile raster releases the volume it holds on the DEM's grid whether its grid is the DEM's,
/// coarser and offset, or finer and offset: the remap is conservative, so the sums agree to
/// round-off (1e-12 relative, a few thousand additions); and the pile flows down the plane
/// with the mass balance closed.
#[test]
fn a_thickness_raster_releases_its_volume_on_any_grid_and_flows() {
    let d = tempfile::tempdir().unwrap();
    let p = plane_scene(d.path(), "thickness_raster = \"relth.asc\"", "");
    // The DEM's grid, from a scene released by a polygon.
    let q = plane_scene(
        &d.path().join("q"),
        "polygon = [[20.0, -30.0], [80.0, -30.0], [80.0, 30.0], [20.0, 30.0]]\nthickness_m = 1.0",
        "",
    );
    let (_, base) = load_scene(&q, &[]).unwrap();
    let g = base.dem.geom.clone();
    let i0 = ((20.0 - g.x_min) / g.cell).floor();
    let j0 = ((-40.0 - g.y_min) / g.cell).floor();
    let (ax, ay) = (g.x_min + i0 * g.cell, g.y_min + j0 * g.cell);
    for (x0, y0, cell, n) in [
        (ax, ay, g.cell, 20),
        (13.3, -41.7, 7.0, 14),
        (17.1, -33.9, 1.7, 60),
    ] {
        let r = pile(x0, y0, cell, n);
        io::write_raster(&d.path().join("relth.asc"), &r, RasterFormat::Ascii).unwrap();
        let (_, sc) = load_scene(&p, &[]).unwrap();
        let (want, got) = (raster_volume(&r), release_sum(&sc));
        assert!(want > 1000.0);
        assert!(
            (got - want).abs() <= 1e-12 * want,
            "cell {cell} m from ({x0}, {y0}): {got} m³ on the DEM, {want} m³ in the raster"
        );
        let top = sc.release_depth.iter().fold(0.0f64, |a, b| a.max(*b));
        assert!(top <= 3.0 && top > 1.0, "no new extrema: {top}");
    }
    let (_, sc) = load_scene(&p, &[]).unwrap();
    let o = solver::run(&sc, &RunOptions::default(), &mut ()).unwrap();
    assert!(o.max_speed_m_s > 5.0, "the pile flows: {}", o.max_speed_m_s);
    let moved = (0..sc.dem.geom.len())
        .filter(|&c| sc.release_depth[c] == 0.0 && o.peak_depth[c] > 0.1)
        .count();
    assert!(moved > 20, "{moved} cells reached outside the pile");
    assert!(o.budget.rel_error() < 1e-12, "{:e}", o.budget.rel_error());
}

/// Masked by polygons, a uniform 1 m raster releases what `thickness_m = 1` does, cell for
/// cell; outside them nothing.
#[test]
fn a_thickness_raster_masked_by_areas_releases_inside_them_only() {
    let d = tempfile::tempdir().unwrap();
    let ring = rect(20.0, -30.0, 80.0, 30.0);
    geojson(&d.path().join("rel.geojson"), &[(&ring, "")]);
    let g = GridGeom::new(100, 50, -10.0, -110.0, 5.0);
    io::write_raster(
        &d.path().join("relth.asc"),
        &Raster::filled(g, 1.0),
        RasterFormat::Ascii,
    )
    .unwrap();
    let p = plane_scene(
        d.path(),
        "areas = \"rel.geojson\"\nthickness_raster = \"relth.asc\"",
        "",
    );
    let (_, masked) = load_scene(&p, &[]).unwrap();
    let q = plane_scene(
        &d.path().join("q"),
        "polygon = [[20.0, -30.0], [80.0, -30.0], [80.0, 30.0], [20.0, 30.0]]\nthickness_m = 1.0",
        "",
    );
    let (_, plain) = load_scene(&q, &[]).unwrap();
    assert!(release_sum(&plain) > 0.0);
    for (a, b) in masked.release_depth.iter().zip(&plain.release_depth) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
}

#[test]
fn bad_thickness_rasters_are_refused_naming_the_file_and_key() {
    let d = tempfile::tempdir().unwrap();
    let p = plane_scene(d.path(), "thickness_raster = \"relth.asc\"", "");
    let write = |r: &Raster<f64>| {
        io::write_raster(&d.path().join("relth.asc"), r, RasterFormat::Ascii).unwrap()
    };
    let mut r = pile(20.0, -40.0, 5.0, 20);
    r.set(3, 4, -0.5);
    write(&r);
    let e = err_of(&p, &[]);
    assert!(
        e.contains("relth.asc") && e.contains("release.thickness_raster") && e.contains("-0.5"),
        "{e}"
    );
    write(&pile(5000.0, 5000.0, 5.0, 20));
    let e = err_of(&p, &[]);
    assert!(
        e.contains("does not overlap the DEM") && e.contains("relth.asc"),
        "{e}"
    );
    // A DEM and a raster in different CRSs.
    let (_, plain) = load_scene(
        &plane_scene(&d.path().join("q"), "polygon = [[20.0, -30.0], [80.0, -30.0], [80.0, 30.0], [20.0, 30.0]]\nthickness_m = 1.0", ""),
        &[],
    )
    .unwrap();
    let mut dem = plain.dem.clone();
    dem.geom.crs_wkt = Some(io::crs::wkt_for_epsg(31287));
    io::write_raster(&d.path().join("dem.asc"), &dem, RasterFormat::Ascii).unwrap();
    let mut r = pile(20.0, -40.0, 5.0, 20);
    r.geom.crs_wkt = Some(io::crs::wkt_for_epsg(32632));
    write(&r);
    let p = scene_with(
        d.path(),
        "[terrain]\ndem = \"dem.asc\"",
        "thickness_raster = \"relth.asc\"",
        "",
    );
    let e = err_of(&p, &[]);
    assert!(e.contains("relth.asc") && e.contains("CRS"), "{e}");
}

/// A secondary area downslope on the path is released when the flow reaches it (t > 0), its
/// volume in the budget, which still closes; one upslope and aside is never reached.
#[test]
fn a_secondary_area_on_the_path_is_triggered_and_one_off_it_is_not() {
    let d = tempfile::tempdir().unwrap();
    let on = rect(150.0, -30.0, 200.0, 30.0);
    let off = rect(0.0, 60.0, 15.0, 95.0);
    geojson(&d.path().join("sec.geojson"), &[(&on, ""), (&off, "")]);
    let rel =
        "polygon = [[20.0, -30.0], [80.0, -30.0], [80.0, 30.0], [20.0, 30.0]]\nthickness_m = 2.0";
    let p = plane_scene(
        d.path(),
        rel,
        "[secondary_release]\nareas = \"sec.geojson\"\nthickness_m = 0.5\n",
    );
    let (_, sc) = load_scene(&p, &[]).unwrap();
    assert_eq!(sc.secondary.len(), 2);
    let o = solver::run(&sc, &RunOptions::default(), &mut ()).unwrap();
    let (a, b) = (&o.secondary[0], &o.secondary[1]);
    let t = a.trigger_time_s.expect("the area on the path is triggered");
    assert!(t > 0.0 && t < o.simulated_time_s, "{t}");
    assert!(b.trigger_time_s.is_none(), "{b:?}");
    let cos = 35f64.to_radians().cos();
    let want = sc.secondary[0].cells.len() as f64 * 0.5 / cos * 25.0;
    assert!(
        (a.volume_m3 - want).abs() < 1e-9 * want,
        "{} vs {want}",
        a.volume_m3
    );
    assert!(
        (o.budget.secondary_released_m3 - a.volume_m3).abs() < 1e-12 * want,
        "{:?}",
        o.budget
    );
    assert!(o.budget.rel_error() < 1e-12, "{:e}", o.budget.rel_error());
    let total = o.budget.flowing_m3 + o.budget.deposited_m3 + o.budget.outflow_m3;
    let src = o.budget.released_m3 + a.volume_m3;
    assert!((total - src).abs() < 1e-10 * src, "{total} vs {src}");
    // Overlapping the primary release is refused.
    geojson(
        &d.path().join("sec.geojson"),
        &[(&rect(60.0, -10.0, 100.0, 10.0), "")],
    );
    let e = err_of(&p, &[]);
    assert!(
        e.contains("overlaps the primary release") && e.contains("sec.geojson"),
        "{e}"
    );
}

/// Two release files are two scenarios: `granava run` writes each into its own folder with its
/// own volume, and the index; a command that needs one release refuses the scene, naming
/// `release.scenario`, and accepts it with one picked.
#[test]
fn two_release_files_run_as_two_scenarios() {
    let d = tempfile::tempdir().unwrap();
    geojson(
        &d.path().join("small.geojson"),
        &[(&rect(20.0, -10.0, 40.0, 10.0), "")],
    );
    geojson(
        &d.path().join("big.geojson"),
        &[(&rect(20.0, -30.0, 80.0, 30.0), "")],
    );
    let p = plane_scene(
        d.path(),
        "areas = [\"small.geojson\", \"big.geojson\"]\nthickness_m = 1.0",
        "",
    );
    let e = err_of(&p, &[]);
    assert!(
        e.contains("release.scenario") && e.contains("small") && e.contains("big"),
        "{e}"
    );
    let pick = |n: &str| {
        let (_, sc) = load_scene(&p, &[("release.scenario".into(), n.into())]).unwrap();
        sc.release_depth.iter().sum::<f64>() * 25.0 / 35f64.to_radians().cos()
    };
    let (vs, vb) = (pick("small"), pick("big"));
    assert!(vb > 2.0 * vs && vs > 0.0);
    let out = d.path().join("out");
    let o = granava()
        .args(["-q", "run"])
        .arg(&p)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for (n, v) in [("small", vs), ("big", vb)] {
        let s: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(n).join("summary.json")).unwrap(),
        )
        .unwrap();
        let got = s["released_volume_m3"].as_f64().unwrap();
        assert!((got - v).abs() < 1e-9 * v, "{n}: {got} vs {v}");
    }
    let (h, rows) = read_csv(&out.join("scenarios.csv"));
    assert_eq!(h[0], "scenario");
    assert_eq!(rows.len(), 2);
    assert_eq!((rows[0][0].as_str(), rows[1][0].as_str()), ("small", "big"));
    assert!(out.join("manifest.json").is_file());
    // A hazard ensemble on it is refused with the key and the fix.
    let ens = d.path().join("ens.toml");
    std::fs::write(
        &ens,
        format!(
            "scene = {:?}\nmembers = 2\nseed = 1\n[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [0.01]\n",
            p.to_str().unwrap()
        ),
    )
    .unwrap();
    let o = granava()
        .args(["-q", "hazard"])
        .arg(&ens)
        .arg("--out")
        .arg(d.path().join("hz"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("release.scenario"), "{e}");
    // So is a calibration against a site on it.
    std::fs::write(
        d.path().join("site.toml"),
        "name = \"s\"\nscene = \"scene.toml\"\nrunout_points = [[300.0, 0.0]]\n",
    )
    .unwrap();
    let cal = d.path().join("cal.toml");
    std::fs::write(
        &cal,
        "site = \"site.toml\"\n[[parameter]]\nname = \"friction.mu\"\nmin = 0.1\nmax = 0.4\n[optimiser]\nmax_evaluations = 2\n",
    )
    .unwrap();
    let o = granava()
        .args(["-q", "calibrate"])
        .arg(&cal)
        .arg("--out")
        .arg(d.path().join("cal"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("release.scenario"), "{e}");
}

/// A text attribute splits one file into scenarios, one per value; a missing attribute and
/// two files of the same name are refused.
#[test]
fn a_scenario_attribute_splits_one_file() {
    let d = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        rect(20.0, -30.0, 40.0, -10.0),
        rect(20.0, 10.0, 40.0, 30.0),
        rect(50.0, -30.0, 80.0, 30.0),
    );
    geojson(
        &d.path().join("rel.geojson"),
        &[
            (&a, "\"name\": \"left/right\""),
            (&b, "\"name\": \"left/right\""),
            (&c, "\"name\": \"big\""),
        ],
    );
    let p = plane_scene(
        d.path(),
        "areas = \"rel.geojson\"\nscenario_attribute = \"name\"\nthickness_m = 1.0",
        "",
    );
    let (_, sc) = load_scene(&p, &[("release.scenario".into(), "left_right".into())]).unwrap();
    assert_eq!(sc.release_outline.len(), 2);
    let (_, sc) = load_scene(&p, &[("release.scenario".into(), "big".into())]).unwrap();
    assert_eq!(sc.release_outline.len(), 1);
    let e = err_of(&p, &[("release.scenario".into(), "nope".into())]);
    assert!(e.contains("nope") && e.contains("left_right"), "{e}");
    let e = err_of(&p, &[("release.scenario_attribute".into(), "zone".into())]);
    assert!(e.contains("zone") && e.contains("rel.geojson"), "{e}");
    std::fs::create_dir_all(d.path().join("x")).unwrap();
    geojson(&d.path().join("x/rel.geojson"), &[(&c, "")]);
    let e = err_of(
        &plane_scene(
            d.path(),
            "areas = [\"rel.geojson\", \"x/rel.geojson\"]\nthickness_m = 1.0",
            "",
        ),
        &[],
    );
    assert!(e.contains("same name"), "{e}");
}

/// #38 item 13: a release scenario whose folder would be a file the scenarios run writes into
/// `--out` (`manifest.json`, `scenarios.csv`) is refused when the scene is read, before the
/// first scenario runs (it used to fail, or clash, after all of them had run).
#[test]
fn a_scenario_named_like_the_runs_own_files_is_refused_before_running() {
    let poly = r#"{"type":"FeatureCollection","features":[{"type":"Feature","properties":{},"geometry":{"type":"Polygon","coordinates":[[[10,-15],[40,-15],[40,15],[10,15],[10,-15]]]}}]}"#;
    for stem in ["manifest.json", "scenarios.csv", "Scenarios.CSV"] {
        let d = tempfile::tempdir().unwrap();
        for f in ["a.geojson".to_string(), format!("{stem}.geojson")] {
            std::fs::write(d.path().join(f), poly).unwrap();
        }
        let scene = common::PLANE_SCENE.replace(
            "polygon = [[10.0, -15.0], [40.0, -15.0], [40.0, 15.0], [10.0, 15.0]]",
            &format!("areas = [\"a.geojson\", \"{stem}.geojson\"]"),
        );
        assert!(scene.contains("areas ="), "the shared scene changed");
        std::fs::write(d.path().join("scene.toml"), scene).unwrap();
        let out = d.path().join("out");
        let o = common::granava()
            .args(["-q", "run"])
            .arg(d.path().join("scene.toml"))
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{stem}: accepted:\n{err}");
        assert!(
            err.contains(&format!("`{stem}`")) && err.contains("rename the release file"),
            "{stem}: the message names neither the folder nor the fix:\n{err}"
        );
        assert!(
            !out.join("a").exists(),
            "{stem}: the first scenario ran before the refusal"
        );
    }
}

#[test]
fn a_release_polygon_past_the_dems_edge_is_warned_with_what_is_lost() {
    let d = tempfile::tempdir().unwrap();
    // The plane spans y −100..100 m: this 60 × 60 m release has half its area beyond y = 100.
    let p = plane_scene(
        d.path(),
        "polygon = [[20.0, 70.0], [80.0, 70.0], [80.0, 130.0], [20.0, 130.0]]\nthickness_m = 2.0",
        "",
    );
    let base = granava::config::SceneBase::load(&p).expect("loads");
    let w = base.warnings.join("\n");
    assert!(
        w.contains("release.polygon") && w.contains("past the DEM's edge"),
        "{w}"
    );
    // About half of 3600 m² is lost, at 2 m: some 3600 m³.
    assert!(w.contains("of its 3600 m²"), "{w}");
    // Inside the DEM: no such warning.
    let p = plane_scene(
        d.path(),
        "polygon = [[20.0, 10.0], [80.0, 10.0], [80.0, 70.0], [20.0, 70.0]]\nthickness_m = 2.0",
        "",
    );
    let base = granava::config::SceneBase::load(&p).expect("loads");
    assert!(
        !base
            .warnings
            .iter()
            .any(|w| w.contains("past the DEM's edge")),
        "{:?}",
        base.warnings
    );
}

/// A calibration's evaluations and an ensemble's members are variants built in memory from
/// the scene read once (issue #36): each is the scene the file gives with the same overrides,
/// to the bit, whichever sections the overrides name (physics only, the release too, the
/// terrain or the output), and none reads the scene file again: it is overwritten here after
/// the base was read.
#[test]
fn scene_variants_are_the_files_scene_with_its_overrides_built_in_memory() {
    use toml::Value::Float;
    let d = tempfile::tempdir().unwrap();
    let p = plane_scene(
        d.path(),
        "polygon = [[20.0, 10.0], [80.0, 10.0], [80.0, 70.0], [20.0, 70.0]]\nthickness_m = 2.0",
        "",
    );
    let base = granava::config::SceneBase::load(&p).expect("loads");
    let ov = |kv: &[(&str, f64)]| -> Vec<(String, toml::Value)> {
        kv.iter().map(|(k, v)| (k.to_string(), Float(*v))).collect()
    };
    let cases = [
        ov(&[]),
        ov(&[("friction.mu", 0.3)]),
        ov(&[("release.thickness_m", 1.5), ("friction.xi", 800.0)]),
        ov(&[("terrain.synthetic.slope_deg", 30.0)]),
        ov(&[
            ("output.pressure_threshold_kpa", 3.0),
            ("numerics.cfl", 0.4),
        ]),
    ];
    let expected: Vec<Scene> = cases
        .iter()
        .map(|o| load_scene(&p, o).expect("the file with overrides").1)
        .collect();
    std::fs::write(&p, "not a scene any more").unwrap();
    for (o, want) in cases.iter().zip(&expected) {
        let (_, got) = base.variant(o).expect("a variant");
        assert_eq!(format!("{got:?}"), format!("{want:?}"), "overrides {o:?}");
    }
    // A variant the scene does not take is refused naming the scene file and the key.
    let e = base
        .variant(&ov(&[("friction.nonsense", 1.0)]))
        .expect_err("an unknown key")
        .to_string();
    assert!(e.contains("scene.toml") && e.contains("nonsense"), "{e}");
}
