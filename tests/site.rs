//! Site observations: bad site files get one clear error naming the file and the key, and
//! `granava observe` writes a synthetic twin that loads back and reproduces the simulated mask.

use crate::common;

use common::{granava, root};
use std::path::{Path, PathBuf};

use granava::config::load_scene;
use granava::measure::affected_mask;
use granava::site::{Site, Volume};
use granava::solver::{self, RunOptions};
use granava::terrain::rasterize;

/// 55 × 12 cells of 5 m: x 0..275, y −30..30.
const SCENE: &str = r#"
name = "site test plane"
[terrain.synthetic]
kind = "inclined_plane"
slope_deg = 35.0
length_m = 150.0
runout_m = 150.0
width_m = 60.0
cell_m = 5.0
transition_radius_m = 50.0

[release]
polygon = [[10.0, -15.0], [40.0, -15.0], [40.0, 15.0], [10.0, 15.0]]
thickness_m = 1.5

[friction]
law = "voellmy"
mu = 0.3
xi = 800.0
"#;

/// A temp dir holding `scene.toml` and an empty `site/` folder.
fn setup() -> (tempfile::TempDir, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("scene.toml"), SCENE).unwrap();
    let site = d.path().join("site");
    std::fs::create_dir_all(&site).unwrap();
    (d, site)
}

fn polygon_geojson(rings: &[&[(f64, f64)]]) -> String {
    let rings: Vec<Vec<[f64; 2]>> = rings
        .iter()
        .map(|r| {
            let mut v: Vec<[f64; 2]> = r.iter().map(|&(x, y)| [x, y]).collect();
            v.push(v[0]);
            v
        })
        .collect();
    serde_json::json!({
        "type": "FeatureCollection",
        "features": [{
            "type": "Feature",
            "properties": {},
            "geometry": { "type": "Polygon", "coordinates": rings },
        }],
    })
    .to_string()
}

/// Writes `site.toml` (with `body` after the name and scene) and loads it, returning the error.
fn err_of(site: &Path, body: &str) -> String {
    let p = site.join("site.toml");
    std::fs::write(
        &p,
        format!("name = \"test\"\nscene = \"../scene.toml\"\n{body}\n"),
    )
    .unwrap();
    match Site::load(&p) {
        Ok(s) => panic!("site was accepted: {body}\n{:?}", s.file),
        Err(e) => {
            let msg = e.to_string();
            assert!(
                msg.contains("site.toml"),
                "error does not name the file: {msg}"
            );
            msg
        }
    }
}

const SQUARE: &[(f64, f64)] = &[(50.0, -10.0), (100.0, -10.0), (100.0, 10.0), (50.0, 10.0)];

#[test]
fn a_good_site_loads() {
    let (_d, site) = setup();
    std::fs::write(site.join("a.geojson"), polygon_geojson(&[SQUARE])).unwrap();
    let p = site.join("site.toml");
    std::fs::write(
        &p,
        r#"name = "good"
scene = "../scene.toml"
affected = "a.geojson"
runout_points = [[120.0, 0.0]]
deposit_volume = { min_m3 = 100.0, max_m3 = 300.0 }
front_positions = [{ t_s = 5.0, distance_m = 60.0 }]
"#,
    )
    .unwrap();
    let s = Site::load(&p).unwrap();
    assert_eq!(
        s.deposit_volume,
        Some(Volume::Range {
            min_m3: 100.0,
            max_m3: 300.0
        })
    );
    assert_eq!(s.affected_by.threshold, 1.0);
    // 10 × 4 cells of 5 m have their centres in the square.
    let m = s.affected_mask().unwrap();
    assert_eq!(m.iter().filter(|v| **v).count(), 40);
    assert!(
        s.domain.iter().all(|v| *v),
        "the corridor covers the narrow plane"
    );
}

#[test]
fn polygon_outside_the_dem_is_refused() {
    let (_d, site) = setup();
    let far: &[(f64, f64)] = &[(1000.0, 0.0), (1100.0, 0.0), (1100.0, 50.0), (1000.0, 50.0)];
    std::fs::write(site.join("a.geojson"), polygon_geojson(&[far])).unwrap();
    let e = err_of(&site, "affected = \"a.geojson\"");
    assert!(
        e.contains("`affected`") && e.contains("outside the DEM") && e.contains("a.geojson"),
        "{e}"
    );
}

#[test]
fn empty_polygon_is_refused() {
    let (_d, site) = setup();
    let empty = serde_json::json!({
        "type": "FeatureCollection",
        "features": [{ "type": "Feature", "properties": {},
                       "geometry": { "type": "Polygon", "coordinates": [] } }],
    });
    std::fs::write(site.join("a.geojson"), empty.to_string()).unwrap();
    let e = err_of(&site, "affected = \"a.geojson\"");
    assert!(
        e.contains("`affected`") && e.contains("empty polygon"),
        "{e}"
    );
    // A layer without features, and a ring of two points.
    std::fs::write(
        site.join("b.geojson"),
        r#"{"type": "FeatureCollection", "features": []}"#,
    )
    .unwrap();
    let e = err_of(&site, "deposit = \"b.geojson\"");
    assert!(e.contains("`deposit`") && e.contains("no features"), "{e}");
    std::fs::write(
        site.join("c.geojson"),
        polygon_geojson(&[&[(50.0, 0.0), (60.0, 0.0)]]),
    )
    .unwrap();
    let e = err_of(&site, "affected = \"c.geojson\"");
    assert!(e.contains("degenerate"), "{e}");
}

#[test]
fn self_intersecting_polygon_is_refused() {
    let (_d, site) = setup();
    // An uneven bow-tie (a symmetric one has zero area and is refused as degenerate).
    let bow: &[(f64, f64)] = &[(50.0, -10.0), (100.0, 10.0), (100.0, -10.0), (50.0, 20.0)];
    std::fs::write(site.join("a.geojson"), polygon_geojson(&[bow])).unwrap();
    let e = err_of(&site, "affected = \"a.geojson\"");
    assert!(
        e.contains("`affected`")
            && e.contains("intersects itself")
            && e.contains("edges 0 and 2 meet at (80.0, 2.0)"),
        "{e}"
    );
}

#[test]
fn bad_volumes_are_refused() {
    let (_d, site) = setup();
    let e = err_of(&site, "deposit_volume = { min_m3 = 3e5, max_m3 = 1e5 }");
    assert!(
        e.contains("`deposit_volume`") && e.contains("larger than max_m3"),
        "{e}"
    );
    let e = err_of(
        &site,
        "deposit_volume = { value_m3 = -5.0, sigma_m3 = 1.0 }",
    );
    assert!(e.contains("value_m3") && e.contains("≥ 0"), "{e}");
    let e = err_of(&site, "deposit_volume = { value_m3 = 5.0, min_m3 = 1.0 }");
    assert!(e.contains("either"), "{e}");
}

#[test]
fn unknown_keys_are_refused() {
    let (_d, site) = setup();
    let e = err_of(&site, "runout_points = [[100.0, 0.0]]\ncolour = \"red\"");
    assert!(e.contains("unknown field") && e.contains("colour"), "{e}");
    let e = err_of(
        &site,
        "runout_points = [[100.0, 0.0]]\n[affected_by]\nfield = \"peak_pressure_kpa\"\nlimit = 2.0",
    );
    assert!(e.contains("unknown field") && e.contains("limit"), "{e}");
    let e = err_of(&site, "[affected_by]\nfield = \"pressure\"");
    assert!(e.contains("peak_pressure_kpa"), "{e}");
}

#[test]
fn other_bad_inputs_are_refused() {
    let (_d, site) = setup();
    let e = err_of(&site, "");
    assert!(e.contains("no observation"), "{e}");
    let e = err_of(&site, "runout_points = [[5000.0, 0.0]]");
    assert!(
        e.contains("`runout_points`") && e.contains("outside"),
        "{e}"
    );
    let e = err_of(
        &site,
        "front_positions = [{ t_s = -1.0, distance_m = 10.0 }]",
    );
    assert!(e.contains("`front_positions`"), "{e}");
    let e = err_of(&site, "affected = \"missing.geojson\"");
    assert!(e.contains("`affected`") && e.contains("not found"), "{e}");
    let p = site.join("site.toml");
    std::fs::write(
        &p,
        "name = \"x\"\nscene = \"../nowhere.toml\"\nrunout_points = [[1.0, 0.0]]\n",
    )
    .unwrap();
    let e = Site::load(&p).unwrap_err().to_string();
    assert!(e.contains("`scene`") && e.contains("nowhere.toml"), "{e}");
}

fn observe(scene: &Path, out: &Path, extra: &[&str]) {
    let st = granava()
        .args(["-q", "observe"])
        .arg(scene)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
}

#[test]
fn observe_round_trip_reproduces_the_simulated_mask() {
    let (d, _) = setup();
    let scene = d.path().join("scene.toml");
    let out = d.path().join("obs/twin");
    observe(&scene, &out, &["--set", "friction.mu=0.35"]);
    for f in [
        "site.toml",
        "affected.geojson",
        "deposit.geojson",
        "truth.toml",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let site = Site::load(&out.join("site.toml")).unwrap();
    assert_eq!(
        site.file.affected.as_deref(),
        Some(out.join("affected.geojson").as_path())
    );
    let text = std::fs::read_to_string(out.join("site.toml")).unwrap();
    assert!(text.contains("scene = \"../../scene.toml\""), "{text}");
    assert!(text.contains("#   friction.mu = 0.35"), "{text}");
    assert!(text.contains("#   friction.mu=0.35"), "{text}");
    let truth: toml::Table =
        toml::from_str(&std::fs::read_to_string(out.join("truth.toml")).unwrap()).unwrap();
    assert_eq!(truth["overrides"]["friction.mu"].as_float(), Some(0.35));
    assert_eq!(truth["friction"]["mu"].as_float(), Some(0.35));

    // The same run in the library.
    let ov = vec![granava::config::parse_override("friction.mu=0.35").unwrap()];
    let (_, sc) = load_scene(&scene, &ov).unwrap();
    let outcome = solver::run(&sc, &RunOptions::default(), &mut ()).unwrap();
    let mask = affected_mask(&outcome, 1.0);
    assert!(mask.iter().filter(|m| **m).count() > 20);
    assert_eq!(site.affected_mask().unwrap(), mask);
    let dep: Vec<bool> = outcome.final_depth.iter().map(|h| *h > 0.1).collect();
    assert_eq!(site.deposit_mask().unwrap(), dep);
    assert_eq!(
        site.deposit_volume,
        Some(Volume::Value {
            value_m3: outcome.budget.deposited_m3 + outcome.budget.flowing_m3,
            sigma_m3: 0.0
        })
    );
    // The runout point is the masked cell furthest along the thalweg.
    let r = granava::measure::runout_m(&sc, &mask).unwrap();
    let (x, y) = site.runout_points[0];
    let g = &sc.dem.geom;
    let (i, j) = g.cell_of(x, y).unwrap();
    assert!(mask[g.idx(i, j)]);
    assert_eq!(sc.thalweg_s.as_ref().unwrap()[g.idx(i, j)], r);
    assert_eq!(rasterize(g, site.affected.as_ref().unwrap()), mask);
}

#[test]
fn jitter_and_volume_error_follow_the_seed() {
    let (d, _) = setup();
    let scene = d.path().join("scene.toml");
    let args = |seed: &'static str| {
        [
            "--seed",
            seed,
            "--outline-jitter-m",
            "4.0",
            "--volume-error",
            "0.2",
        ]
    };
    let (a, b, c) = (d.path().join("a"), d.path().join("b"), d.path().join("c"));
    observe(&scene, &a, &args("7"));
    observe(&scene, &b, &args("7"));
    observe(&scene, &c, &args("8"));
    let read = |dir: &Path, f: &str| std::fs::read(dir.join(f)).unwrap();
    for f in [
        "affected.geojson",
        "deposit.geojson",
        "site.toml",
        "truth.toml",
    ] {
        assert_eq!(read(&a, f), read(&b, f), "{f} differs for the same seed");
    }
    for f in ["affected.geojson", "deposit.geojson", "site.toml"] {
        assert_ne!(read(&a, f), read(&c, f), "{f} is the same for another seed");
    }
    let (sa, sc) = (
        Site::load(&a.join("site.toml")).unwrap(),
        Site::load(&c.join("site.toml")).unwrap(),
    );
    let Some(Volume::Value { value_m3, sigma_m3 }) = sa.deposit_volume else {
        panic!("{:?}", sa.deposit_volume)
    };
    // σ/value is the stated relative error (the calibration's default volume_sigma).
    assert!(
        (sigma_m3 / value_m3 - 0.2).abs() < 1e-12,
        "{value_m3} ± {sigma_m3}"
    );
    assert_ne!(sa.deposit_volume, sc.deposit_volume);
    // Jitter of up to 4 m on 5 m cells moves some cell centres (2.5 m from an edge) across the
    // outline, but most of the mask survives rasterising.
    let exact = d.path().join("exact");
    observe(&scene, &exact, &[]);
    let m0 = Site::load(&exact.join("site.toml"))
        .unwrap()
        .affected_mask()
        .unwrap();
    let m1 = sa.affected_mask().unwrap();
    let differ = m0.iter().zip(&m1).filter(|(x, y)| x != y).count();
    let n = m0.iter().filter(|v| **v).count();
    assert!(differ > 0 && differ * 4 < n, "{differ} of {n} cells differ");
    // The volume is the exact twin's times exp(0.2 z): a different value, of the same order.
    let Some(Volume::Value { value_m3: v0, .. }) =
        Site::load(&exact.join("site.toml")).unwrap().deposit_volume
    else {
        panic!()
    };
    let z = (value_m3 / v0).ln() / 0.2;
    assert!(z != 0.0 && z.abs() < 5.0, "z = {z}");
    // truth.toml records the noise in the calibration's units: the outline's sd is half the
    // jitter (uniform over a disc), the volume's the relative error, the runout point exact.
    let truth: toml::Table =
        toml::from_str(&std::fs::read_to_string(a.join("truth.toml")).unwrap()).unwrap();
    let noise = truth["noise"].as_table().unwrap();
    assert_eq!(noise["outline_jitter_m"].as_float(), Some(4.0));
    assert_eq!(noise["outline_sd_m"].as_float(), Some(2.0));
    assert_eq!(noise["volume_sigma"].as_float(), Some(0.2));
    assert_eq!(noise["runout_sigma_m"].as_float(), Some(0.0));
}

/// `--runout-error-m σ` moves the runout point along the thalweg: its projection, the runout a
/// calibration reads, is the simulated runout plus a seeded N(0, σ) draw, recorded in
/// truth.toml beside the simulated one.
#[test]
fn runout_error_moves_the_point_along_the_thalweg() {
    let (d, _) = setup();
    let scene = d.path().join("scene.toml");
    let (_, sc) = load_scene(&scene, &[]).unwrap();
    let line = sc.thalweg.as_ref().unwrap();
    let mut z = Vec::new();
    for seed in ["1", "2", "3"] {
        let dir = d.path().join(format!("r{seed}"));
        observe(&scene, &dir, &["--seed", seed, "--runout-error-m", "15"]);
        let truth: toml::Table =
            toml::from_str(&std::fs::read_to_string(dir.join("truth.toml")).unwrap()).unwrap();
        assert_eq!(truth["noise"]["runout_sigma_m"].as_float(), Some(15.0));
        let oc = &truth["outcome"];
        let (obs, sim) = (
            oc["runout_m"].as_float().unwrap(),
            oc["simulated_runout_m"].as_float().unwrap(),
        );
        let site = Site::load(&dir.join("site.toml")).unwrap();
        let (x, y) = site.runout_points[0];
        let (s, off) = line.project(x, y);
        assert!(
            (s - obs).abs() < 1e-6 && off < 1e-6,
            "s {s} vs {obs}, off {off}"
        );
        z.push((obs - sim) / 15.0);
    }
    assert!(z.iter().all(|v| *v != 0.0 && v.abs() < 5.0), "{z:?}");
    assert!(z[0] != z[1] && z[1] != z[2], "{z:?}");
}

#[test]
fn observe_refuses_bad_arguments() {
    let (d, _) = setup();
    let scene = d.path().join("scene.toml");
    let st = granava()
        .args(["-q", "observe"])
        .arg(&scene)
        .arg("--out")
        .arg(d.path().join("x"))
        .arg("--outline-jitter-m=-1")
        .output()
        .unwrap();
    assert!(!st.status.success());
    let e = String::from_utf8_lossy(&st.stderr);
    assert!(e.contains("--outline-jitter-m"), "{e}");
    let st = granava()
        .args(["-q", "observe"])
        .arg(&scene)
        .arg("--out")
        .arg(d.path().join("y"))
        .args(["--set", "terrain.synthetic.cell_m=10.0"])
        .output()
        .unwrap();
    assert!(!st.status.success());
    let e = String::from_utf8_lossy(&st.stderr);
    assert!(e.contains("change the grid"), "{e}");
}

#[test]
fn shipped_sites_load() {
    for name in [
        "avakot-twin",
        "avakot-granular-twin",
        "gongen-dry-twin",
        "gongen-dry-paper",
    ] {
        let p = root().join("observations").join(name).join("site.toml");
        let s = Site::load(&p).unwrap_or_else(|e| panic!("{e}"));
        assert!(!s.name.is_empty());
    }
    let paper = Site::load(&root().join("observations/gongen-dry-paper/site.toml")).unwrap();
    assert!(paper.affected.is_none());
    assert_eq!(
        paper.deposit_volume,
        Some(Volume::Range {
            min_m3: 1e5,
            max_m3: 3e5
        })
    );
    assert_eq!(paper.flow_volumes.len(), 1);
}

#[test]
fn gongen_twin_is_reproduced_from_its_truth() {
    let dir = root().join("observations/gongen-dry-twin");
    let site = Site::load(&dir.join("site.toml")).unwrap();
    let truth: toml::Table =
        toml::from_str(&std::fs::read_to_string(dir.join("truth.toml")).unwrap()).unwrap();
    let ov: Vec<(String, toml::Value)> = truth["overrides"]
        .as_table()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    assert_eq!(
        ov.len(),
        2,
        "phi_prime and delta_deg differ from the defaults"
    );
    let (_, sc) = load_scene(&site.scene_path, &ov).unwrap();
    let outcome = solver::run(&sc, &RunOptions::default(), &mut ()).unwrap();
    assert_eq!(site.affected_mask().unwrap(), affected_mask(&outcome, 1.0));
}

/// The twin of the README's main job (observations/avakot-granular-twin) still follows from its
/// truth: the scene with the truth's overrides gives the affected cells and the deposit volume
/// it records, so a change of the physics that moves them cannot leave the main job
/// calibrating against a stale twin. Its outline is jittered, so the cells are compared as
/// counts; the volume to the solver's rounding. One granular run at 10 m cells, about 1 s.
#[test]
fn avakot_granular_twin_is_reproduced_from_its_truth() {
    let dir = root().join("observations/avakot-granular-twin");
    let site = Site::load(&dir.join("site.toml")).unwrap();
    let truth: toml::Table =
        toml::from_str(&std::fs::read_to_string(dir.join("truth.toml")).unwrap()).unwrap();
    let ov: Vec<(String, toml::Value)> = truth["overrides"]
        .as_table()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let names: Vec<&str> = ov.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(
        names,
        [
            "erosion.head_length_m",
            "friction.delta_deg",
            "friction.phi_prime",
            "snow.a_c"
        ],
        "the truth differs from the scene in all four calibrated parameters"
    );
    let (_, sc) = load_scene(&site.scene_path, &ov).unwrap();
    let out = solver::run(&sc, &RunOptions::default(), &mut ()).unwrap();
    let cells = affected_mask(&out, 1.0).iter().filter(|&&a| a).count();
    let oc = truth["outcome"].as_table().unwrap();
    assert_eq!(cells as i64, oc["affected_cells"].as_integer().unwrap());
    let v = out.budget.deposited_m3 + out.budget.flowing_m3;
    let v_truth = oc["deposit_volume_m3"].as_float().unwrap();
    assert!((v - v_truth).abs() <= 1e-9 * v_truth, "{v} vs {v_truth}");
    // The observed volume carries the stated 10 % error (the sd of its log): drawn, not the
    // simulated value, with σ/value = 0.1.
    let Some(Volume::Value { value_m3, sigma_m3 }) = site.deposit_volume else {
        panic!("{:?}", site.deposit_volume)
    };
    assert_eq!(value_m3, oc["observed_volume_m3"].as_float().unwrap());
    assert!((sigma_m3 - 0.1 * value_m3).abs() < 1e-9 * value_m3);
    assert!((value_m3 - v_truth).abs() > 1e-3 * v_truth);
    // The runout point carries the calibration's 20 m: its projection is the recorded
    // observed runout, not the simulated one.
    assert_eq!(truth["noise"]["runout_sigma_m"].as_float(), Some(20.0));
    let line = sc.thalweg.as_ref().unwrap();
    let (x, y) = site.runout_points[0];
    let s_obs = line.project(x, y).0;
    assert!((s_obs - oc["runout_m"].as_float().unwrap()).abs() < 1e-6);
    let s_sim = granava::measure::runout_m(&sc, &affected_mask(&out, 1.0)).unwrap();
    assert_eq!(s_sim, oc["simulated_runout_m"].as_float().unwrap());
    assert!((s_obs - s_sim).abs() > 1e-3, "{s_obs} {s_sim}");
}

#[test]
fn polygon_in_another_crs_is_refused() {
    let (_d, site) = setup();
    let (x, y) = (178425.0, 377960.0); // inside the avaKot DEM (EPSG:31287)
    let mut fc: serde_json::Value = serde_json::from_str(&polygon_geojson(&[&[
        (x - 50.0, y - 50.0),
        (x + 50.0, y - 50.0),
        (x + 50.0, y + 50.0),
        (x - 50.0, y + 50.0),
    ]]))
    .unwrap();
    fc["crs"] = serde_json::json!({ "type": "name", "properties": { "name": "urn:ogc:def:crs:EPSG::4326" } });
    std::fs::write(site.join("a.geojson"), fc.to_string()).unwrap();
    let scene = root().join("configs/avakot.toml");
    let p = site.join("site.toml");
    std::fs::write(
        &p,
        format!(
            "name = \"crs\"\nscene = {:?}\naffected = \"a.geojson\"\n",
            scene.to_str().unwrap()
        ),
    )
    .unwrap();
    let e = Site::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("site.toml") && e.contains("`affected`") && e.contains("CRS"),
        "{e}"
    );
    // The same polygon without a CRS is accepted.
    fc.as_object_mut().unwrap().remove("crs");
    std::fs::write(site.join("a.geojson"), fc.to_string()).unwrap();
    Site::load(&p).unwrap();
}

/// `--front-times` and `--point` observe the front along the thalweg and a point's peak speed
/// and arrival time; the site states each point's σ; a calibration reads them as likelihood
/// terms whose simulated value at the truth is the observed one (exact front, a point σ of
/// 1e-9).
#[test]
fn fronts_and_points_are_observed_and_become_likelihood_terms() {
    use granava::calibrate::Calibration;
    use granava::calibrate::Evaluation;
    use granava::calibrate::bayes::likelihood::terms;
    let (d, _) = setup();
    let scene = d.path().join("scene.toml");
    let out = d.path().join("twin");
    observe(
        &scene,
        &out,
        &[
            "--front-times",
            "4,8",
            "--point",
            "100,2",
            "--speed-error-m-s",
            "1e-9",
            "--arrival-error-s",
            "1e-9",
        ],
    );
    let site = Site::load(&out.join("site.toml")).unwrap();
    assert_eq!(site.front_positions.len(), 2);
    assert!(site.front_positions[1].distance_m > site.front_positions[0].distance_m);
    let p = &site.points[0];
    assert_eq!((p.name.as_str(), p.x, p.y), ("p1", 100.0, 2.0));
    let speed = p.peak_speed_m_s.unwrap();
    assert!(speed.value > 1.0 && speed.sigma == 1e-9, "{speed:?}");
    assert!(p.arrival_time_s.unwrap().value > 0.0);
    let cfg = d.path().join("calib.toml");
    std::fs::write(
        &cfg,
        format!(
            "site = {:?}\n[[parameter]]\nname = \"friction.mu\"\nmin = 0.2\nmax = 0.4\n[bayes]\n",
            out.join("site.toml").to_string_lossy()
        ),
    )
    .unwrap();
    let cal = Calibration::load(&cfg).unwrap();
    let ts = terms(&cal);
    let names: Vec<&str> = ts.iter().map(|t| t.name.as_str()).collect();
    for n in ["front_4s", "front_8s", "speed_p1", "arrival_p1"] {
        assert!(names.contains(&n), "{names:?}");
    }
    let e = Evaluation::new(0, vec![0.3], &cal.evaluate(&[0.3]), 0.0, "design");
    for t in ts
        .iter()
        .filter(|t| t.name.starts_with("front") || t.name.ends_with("_p1"))
    {
        let (r, _) = t.residual(t.quantity_of(&e).unwrap());
        assert!(r.abs() < 1e-6, "{}: residual {r} at the truth", t.name);
    }
    // A different μ moves them.
    let e = Evaluation::new(1, vec![0.2], &cal.evaluate(&[0.2]), 0.0, "design");
    let speed = ts.iter().find(|t| t.name == "speed_p1").unwrap();
    assert!(speed.residual(speed.quantity_of(&e).unwrap()).0 > 0.1);
}

/// A `[[point]]` off the DEM, without an observation, with σ 0 or a duplicate name is refused
/// with the entry and the key named; `--point` without a σ is refused.
#[test]
fn bad_points_are_refused() {
    let (d, site) = setup();
    let scene = d.path().join("scene.toml");
    let err = |point: &str| {
        let p = site.join("site.toml");
        std::fs::write(
            &p,
            format!(
                "name = \"x\"\nscene = {:?}\nrunout_points = [[100.0, 0.0]]\n{point}",
                scene.to_string_lossy()
            ),
        )
        .unwrap();
        Site::load(&p)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    };
    let e = err(
        "[[point]]\nname = \"a\"\nx = 9000.0\ny = 0.0\npeak_speed_m_s = { value = 5.0, sigma = 1.0 }\n",
    );
    assert!(
        e.contains("`point` 0") && e.contains("outside the DEM"),
        "{e}"
    );
    let e = err("[[point]]\nname = \"a\"\nx = 100.0\ny = 0.0\n");
    assert!(e.contains("observes nothing"), "{e}");
    let e = err(
        "[[point]]\nname = \"a\"\nx = 100.0\ny = 0.0\narrival_time_s = { value = 5.0, sigma = 0.0 }\n",
    );
    assert!(
        e.contains("`arrival_time_s`") && e.contains("sigma > 0"),
        "{e}"
    );
    let one = "[[point]]\nname = \"a\"\nx = 100.0\ny = 0.0\npeak_speed_m_s = { value = 5.0, sigma = 1.0 }\n";
    let e = err(&format!("{one}{one}"));
    assert!(e.contains("`point` 1") && e.contains("used twice"), "{e}");
    let st = granava()
        .args(["-q", "observe"])
        .arg(&scene)
        .arg("--out")
        .arg(d.path().join("t"))
        .args(["--point", "100,0"])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&st.stderr);
    assert!(
        !st.status.success() && e.contains("--speed-error-m-s"),
        "{e}"
    );
    // Refused before the scene runs: no observation is written.
    assert!(!d.path().join("t/affected.geojson").exists());
    assert!(!d.path().join("t/site.toml").exists());
    let st = granava()
        .args(["-q", "observe"])
        .arg(&scene)
        .arg("--out")
        .arg(d.path().join("t"))
        .args(["--point", "100,0", "--speed-error-m-s=-1"])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&st.stderr);
    assert!(
        !st.status.success() && e.contains("--speed-error-m-s must be an sd"),
        "{e}"
    );
}

#[test]
fn a_volume_error_given_in_percent_or_a_zero_observed_volume_is_refused() {
    let (d, _) = setup();
    let scene = d.path().join("scene.toml");
    let o = granava()
        .args(["-q", "observe"])
        .arg(&scene)
        .arg("--out")
        .arg(d.path().join("twin"))
        .args(["--volume-error", "100"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "accepted --volume-error 100");
    assert!(
        err.contains("--volume-error") && err.contains("0.1 for 10 %"),
        "{err}"
    );
    assert!(!d.path().join("twin/site.toml").exists());
    // A site saying 0 m³ is refused where it is read, not dropped by the calibration.
    observe(&scene, &d.path().join("ok"), &[]);
    let site = d.path().join("ok/site.toml");
    let text = std::fs::read_to_string(&site).unwrap();
    let zero: String = text
        .lines()
        .map(|l| {
            if l.starts_with("value_m3") {
                "value_m3 = 0.0".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    assert_ne!(zero, text, "the twin has a deposit volume");
    std::fs::write(&site, zero).unwrap();
    let e = Site::load(&site)
        .expect_err("a 0 m³ deposit accepted")
        .to_string();
    assert!(e.contains("deposit_volume") && e.contains("0 m³"), "{e}");
}
