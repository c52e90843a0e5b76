//! Bad scene input: each case gets one clear error naming the file, the key or the cell, with a
//! fix. No panics on user input.

use crate::common;

use common::root;
use std::path::Path;

use granava::config::{load_scene, parse_override};

/// Writes a scene into a temp dir and loads it, returning the error text.
fn err_of(dir: &Path, text: &str) -> String {
    let p = dir.join("scene.toml");
    std::fs::write(&p, text).unwrap();
    match load_scene(&p, &[]) {
        Ok(_) => panic!("scene was accepted:\n{text}"),
        Err(e) => {
            let msg = format!("{e}");
            assert!(
                msg.contains("scene.toml") || msg.contains(dir.to_str().unwrap()),
                "error does not name a file: {msg}"
            );
            msg
        }
    }
}

const PLANE: &str = r#"
[terrain.synthetic]
kind = "inclined_plane"
slope_deg = 30.0
length_m = 200.0
runout_m = 100.0
width_m = 100.0
cell_m = 5.0
"#;

fn plane_scene(release: &str, friction: &str) -> String {
    format!("{PLANE}\n{release}\n{friction}\n")
}

const REL: &str = "[release]\npolygon = [[10.0, -10.0], [30.0, -10.0], [30.0, 10.0], [10.0, 10.0]]\nthickness_m = 1.0\n";
const FRIC: &str = "[friction]\nlaw = \"coulomb\"\nmu = 0.4\n";

#[test]
fn a_valid_scene_loads() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("ok.toml");
    std::fs::write(&p, plane_scene(REL, FRIC)).unwrap();
    let (_, sc) = load_scene(&p, &[]).unwrap();
    assert!(sc.release_depth.iter().filter(|h| **h > 0.0).count() > 0);
}

#[test]
fn misspelled_top_level_key() {
    let d = tempfile::tempdir().unwrap();
    let m = err_of(
        d.path(),
        &format!(
            "{}\n[numerics]\ncfl = 0.4\nend_time = 3.0\n",
            plane_scene(REL, FRIC)
        ),
    );
    assert!(m.contains("end_time"), "{m}");
}

#[test]
fn misspelled_release_key() {
    let d = tempfile::tempdir().unwrap();
    let rel = REL.replace("thickness_m", "thicknes_m");
    let m = err_of(d.path(), &plane_scene(&rel, FRIC));
    assert!(m.contains("thicknes_m"), "{m}");
}

#[test]
fn unknown_friction_law_and_key() {
    let d = tempfile::tempdir().unwrap();
    let m = err_of(
        d.path(),
        &plane_scene(REL, "[friction]\nlaw = \"voelmy\"\nmu = 0.2\n"),
    );
    assert!(m.contains("voelmy"), "{m}");
    let m = err_of(
        d.path(),
        &plane_scene(REL, "[friction]\nlaw = \"coulomb\"\nmu = 0.2\nxi = 100.0\n"),
    );
    assert!(m.contains("xi"), "{m}");
}

#[test]
fn negative_thickness() {
    let d = tempfile::tempdir().unwrap();
    let m = err_of(
        d.path(),
        &plane_scene(
            &REL.replace("thickness_m = 1.0", "thickness_m = -0.5"),
            FRIC,
        ),
    );
    assert!(m.contains("-0.5") && m.contains("thickness"), "{m}");
}

#[test]
fn bad_friction_and_numerics_values() {
    let d = tempfile::tempdir().unwrap();
    let m = err_of(
        d.path(),
        &plane_scene(REL, "[friction]\nlaw = \"voellmy\"\nmu = 0.2\nxi = -5.0\n"),
    );
    assert!(m.contains("friction.xi"), "{m}");
    let m = err_of(
        d.path(),
        &format!("{}\n[numerics]\ncfl = 0.9\n", plane_scene(REL, FRIC)),
    );
    assert!(m.contains("numerics.cfl"), "{m}");
    let m = err_of(
        d.path(),
        &format!(
            "{}\n[numerics]\nlive_metric = true\nmetric_refresh_fraction = 0.0\n",
            plane_scene(REL, FRIC)
        ),
    );
    assert!(
        m.contains("numerics.metric_refresh_fraction") && m.contains("(0, 1]"),
        "{m}"
    );
    let m = err_of(
        d.path(),
        &format!(
            "{}\n[numerics]\ncurvatures = true\n",
            plane_scene(REL, FRIC)
        ),
    );
    assert!(m.contains("curvatures"), "{m}");
}

#[test]
fn release_outside_the_dem() {
    let d = tempfile::tempdir().unwrap();
    let rel = "[release]\npolygon = [[1000.0, 1000.0], [1020.0, 1000.0], [1020.0, 1020.0]]\nthickness_m = 1.0\n";
    let m = err_of(d.path(), &plane_scene(rel, FRIC));
    assert!(m.contains("covers no cell of the DEM"), "{m}");
}

#[test]
fn release_on_nodata_cells() {
    // The avaKot DEM is NODATA in its north-west corner.
    let d = tempfile::tempdir().unwrap();
    let dem = root().join("data/avaKot/avaKot.asc");
    let text = format!(
        "[terrain]\ndem = {dem:?}\n[release]\npolygon = [[176980.0, 378800.0], [177020.0, 378800.0], [177020.0, 378760.0], [176980.0, 378760.0]]\nthickness_m = 1.0\n{FRIC}"
    );
    let m = err_of(d.path(), &text);
    assert!(m.contains("NODATA"), "{m}");
}

#[test]
fn missing_dem_file_is_named() {
    let d = tempfile::tempdir().unwrap();
    let text = format!("[terrain]\ndem = \"nowhere/dem.asc\"\n{REL}{FRIC}");
    let m = err_of(d.path(), &text);
    assert!(m.contains("nowhere/dem.asc"), "{m}");
}

#[test]
fn dem_and_polygons_in_different_crs() {
    let d = tempfile::tempdir().unwrap();
    // A release polygon declared in WGS 84 next to a DEM in MGI / Austria Lambert.
    let gj = d.path().join("rel.geojson");
    std::fs::write(
        &gj,
        r#"{"type":"FeatureCollection","crs":{"type":"name","properties":{"name":"urn:ogc:def:crs:EPSG::4326"}},
            "features":[{"type":"Feature","properties":{},"geometry":{"type":"Polygon","coordinates":[[[177800,376700],[177900,376700],[177900,376800],[177800,376800],[177800,376700]]]}}]}"#,
    )
    .unwrap();
    let dem = root().join("data/avaKot/avaKot.asc");
    let text = format!(
        "[terrain]\ndem = {dem:?}\n[release]\nareas = \"rel.geojson\"\nthickness_m = 1.0\n{FRIC}"
    );
    let m = err_of(d.path(), &text);
    assert!(m.contains("CRS") && m.contains("rel.geojson"), "{m}");
}

#[test]
fn nothing_released() {
    let d = tempfile::tempdir().unwrap();
    let m = err_of(d.path(), &plane_scene("[release]\n", FRIC));
    assert!(m.contains("nothing is released"), "{m}");
}

#[test]
fn terrain_needs_exactly_one_source() {
    let d = tempfile::tempdir().unwrap();
    let m = err_of(d.path(), &format!("[terrain]\n{REL}{FRIC}"));
    assert!(m.contains("exactly one"), "{m}");
}

#[test]
fn inflow_segment_leaving_the_dem() {
    let d = tempfile::tempdir().unwrap();
    let rel = "[release.inflow]\nfrom = [10.0, -20.0]\nto = [10.0, 900.0]\ndepth_m = 2.5\nunit_discharge_m2_s = 24.0\nduration_s = 10.0\n";
    let m = err_of(d.path(), &plane_scene(rel, FRIC));
    assert!(
        m.contains("release.inflow") && m.contains("leaves the DEM"),
        "{m}"
    );
}

#[test]
fn override_of_an_unknown_key_is_rejected() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("ok.toml");
    std::fs::write(&p, plane_scene(REL, FRIC)).unwrap();
    let ov = vec![parse_override("friction.muu=0.3").unwrap()];
    let m = format!("{}", load_scene(&p, &ov).unwrap_err());
    assert!(m.contains("muu"), "{m}");
    let ov = vec![parse_override("friction.mu=0.3").unwrap()];
    let (_, sc) = load_scene(&p, &ov).unwrap();
    assert_eq!(sc.friction, granava::physics::Friction::Coulomb { mu: 0.3 });
}

#[test]
fn syntax_error_has_a_line_number() {
    let d = tempfile::tempdir().unwrap();
    let m = err_of(d.path(), "[terrain\ndem = 3\n");
    assert!(m.contains("line 1"), "{m}");
}

/// #38 item 14: a value of the wrong type in a table read by its `law` (`[friction]`) named
/// only the table (`[friction]`, "invalid type: string "abc", expected f64"); it names the key
/// and says what to give.
#[test]
fn a_wrong_value_type_names_the_key() {
    let d = tempfile::tempdir().unwrap();
    let rel = "[release]\npolygon = [[10.0, -20.0], [40.0, -20.0], [40.0, 20.0], [10.0, 20.0]]\nthickness_m = 1.0\n";
    for (friction, key, fix) in [
        (
            "[friction]\nlaw = \"voellmy\"\nmu = \"abc\"\nxi = 800.0\n",
            "`friction.mu` = \"abc\"",
            "as a number",
        ),
        (
            "[friction]\nlaw = \"voellmy\"\nmu = 0.2\nxi = true\n",
            "`friction.xi` = true",
            "as a number",
        ),
    ] {
        let m = err_of(d.path(), &plane_scene(rel, friction));
        assert!(m.contains(key) && m.contains(fix), "{friction}: {m}");
    }
}

/// #38 item 14: `polygon = []` (or two corners) was described in terms of cell centres ("use
/// smaller cells"); it says the outline has too few vertices and how to give one.
#[test]
fn an_empty_release_polygon_says_so() {
    let d = tempfile::tempdir().unwrap();
    let fr = "[friction]\nlaw = \"voellmy\"\nmu = 0.2\nxi = 800.0\n";
    for (poly, n) in [("[]", 0), ("[[10.0, 0.0], [40.0, 0.0]]", 2)] {
        let rel = format!("[release]\npolygon = {poly}\nthickness_m = 1.0\n");
        let m = err_of(d.path(), &plane_scene(&rel, fr));
        assert!(
            m.contains(&format!("release.polygon has {n} vertices"))
                && m.contains("at least 3")
                && !m.contains("cell centre"),
            "{poly}: {m}"
        );
    }
}

#[cfg(unix)]
#[test]
fn a_scene_given_as_a_pipe_is_refused_before_it_is_read_twice() {
    let d = tempfile::tempdir().unwrap();
    let fifo = d.path().join("scene.pipe");
    let st = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo");
    assert!(st.success());
    let e = match load_scene(&fifo, &[]) {
        Ok(_) => panic!("a pipe accepted"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("scene.pipe") && e.contains("pipe"), "{e}");
}

/// `law = "samosat"`: each bad value refused with the key (nested sets by their table), the
/// range and the value; unknown keys and variants named.
#[test]
fn bad_samosat_values_name_the_key() {
    let d = tempfile::tempdir().unwrap();
    let fr = |body: &str| plane_scene(REL, &format!("[friction]\nlaw = \"samosat\"\n{body}"));
    for (body, key) in [
        ("mu = -0.1\n", "friction.mu"),
        ("rs0 = 0.0\n", "friction.rs0"),
        ("kappa = nan\n", "friction.kappa"),
        ("r_m = -0.05\n", "friction.r_m"),
        ("b = 0.0\n", "friction.b"),
        ("tau0_pa = -1.0\n", "friction.tau0_pa"),
        (
            "[friction.small]\nmu = 0.2\nr_m = 0.0\n",
            "friction.small.r_m",
        ),
        ("[friction.medium]\nmu = 12.0\n", "friction.medium.mu"),
        ("vol_class_small_m3 = -1.0\n", "friction.vol_class_small_m3"),
        (
            "vol_class_small_m3 = 5000.0\nvol_class_medium_m3 = 100.0\n",
            "friction.vol_class_medium_m3",
        ),
    ] {
        let m = err_of(d.path(), &fr(body));
        assert!(m.contains(key) && m.contains("got"), "{body}: {m}");
        assert!(
            m.contains("AvaFrame's"),
            "{body}: the default is named as the fix: {m}"
        );
    }
    let m = err_of(d.path(), &fr("xi = 1000.0\n"));
    assert!(m.contains("xi"), "{m}");
    let m = err_of(d.path(), &fr("variant = \"huge\"\n"));
    assert!(m.contains("huge") && m.contains("small"), "{m}");
    let m = err_of(d.path(), &fr("[friction.small]\nmu = 0.2\nkapa = 0.4\n"));
    assert!(m.contains("kapa"), "{m}");
    // A fixed variant and the defaults load.
    let p = d.path().join("ok.toml");
    std::fs::write(&p, fr("variant = \"medium\"\n")).unwrap();
    let (_, sc) = load_scene(&p, &[]).unwrap();
    let granava::physics::Friction::Samosat(s) = &sc.friction else {
        panic!("{:?}", sc.friction)
    };
    let c = s.choice.unwrap();
    assert!(!c.auto && c.law.mu == 0.17 && c.law.rho == 300.0, "{c:?}");
}
