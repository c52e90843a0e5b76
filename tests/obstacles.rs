//! Forests (`[[resistance]]`) and dams (`[[dam]]`): the drag's implicit update, the DEM edit
//! of a dam, their effect on a flow down a coarse synthetic plane, and bad input.

use std::path::Path;

use granava::config::load_scene;
use granava::measure;
use granava::physics::resistance::drag_momentum;
use granava::scene::Scene;
use granava::solver::{self, Outcome, RunOptions};
use granava::terrain::{Crest, GridGeom, Polyline, Raster, burn_dam};

/// A 35° plane 200 m long onto 400 m of flat ground (x runs downhill, the flat from x ≈ 180 m),
/// 60 m wide, 5 m cells; a 2 m release at the top; Voellmy. The flow ends some 50 m into the
/// flat (x ≈ 230 m) at about 20 m/s peak speed.
const PLANE: &str = r#"
[terrain.synthetic]
kind = "inclined_plane"
slope_deg = 35.0
length_m = 200.0
runout_m = 400.0
width_m = 60.0
cell_m = 5.0
transition_radius_m = 50.0

[release]
polygon = [[10.0, -20.0], [40.0, -20.0], [40.0, 20.0], [10.0, 20.0]]
thickness_m = 2.0

[friction]
law = "voellmy"
mu = 0.15
xi = 1000.0

[numerics]
stop_fraction = 0.001
"#;

fn load(dir: &Path, extra: &str) -> Scene {
    let p = dir.join("scene.toml");
    std::fs::write(&p, format!("{PLANE}\n{extra}\n")).unwrap();
    load_scene(&p, &[]).unwrap().1
}

fn run(sc: &Scene) -> Outcome {
    let out = solver::run(sc, &RunOptions::default(), &mut ()).unwrap();
    assert!(
        out.budget.rel_error() < 1e-12,
        "mass balance {}",
        out.budget.rel_error()
    );
    out
}

/// The largest x of a cell whose peak slope-normal depth exceeded `h` (m).
fn reach_x(sc: &Scene, out: &Outcome, h: f64) -> f64 {
    let g = &sc.dem.geom;
    let mut x = f64::NEG_INFINITY;
    for j in 0..g.nrows {
        for i in 0..g.ncols {
            if out.peak_depth[g.idx(i, j)] > h {
                x = x.max(g.center(i, j).0);
            }
        }
    }
    x
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

/// A GeoJSON line across the plane at x, from y = −y0 to y0 (positions [x, y] or [x, y, z]).
fn line_across(x: f64, y0: f64, z: Option<f64>) -> String {
    let pos = |y: f64| match z {
        Some(z) => format!("[{x}, {y}, {z}]"),
        None => format!("[{x}, {y}]"),
    };
    format!(
        r#"{{"type": "FeatureCollection", "features": [{{"type": "Feature", "properties": {{"slope": 60}}, "geometry": {{"type": "LineString", "coordinates": [{}, {}]}}}}]}}"#,
        pos(-y0),
        pos(y0)
    )
}

#[test]
fn the_drag_update_solves_backward_euler_and_never_reverses() {
    for &m in &[1e-9, 0.1, 1.0, 30.0, 1e4] {
        for &a in &[0.0, 1e-6, 0.01, 1.0, 1e6] {
            let r = drag_momentum(m, a);
            assert!((0.0..=m).contains(&r), "m {m}, a {a}: {r}");
            // r + a r² = m to round-off of its terms.
            let resid = r + a * r * r - m;
            assert!(resid.abs() <= 1e-12 * m, "m {m}, a {a}: residual {resid}");
        }
    }
    assert_eq!(drag_momentum(0.0, 1.0), 0.0);
    assert_eq!(drag_momentum(5.0, 0.0), 5.0);
}

#[test]
fn a_dam_is_burnt_as_its_geometry_says() {
    // Flat ground at 100 m, 1 m cells; a line along the centres of row 10.
    let g = GridGeom::new(41, 21, 0.0, 0.0, 1.0);
    let line = Polyline {
        points: vec![(5.5, 10.5), (35.5, 10.5)],
    };
    let (h, slope) = (3.0, 45.0);
    let mut dem = Raster::filled(g.clone(), 100.0);
    let vol = burn_dam(&mut dem, &line, Crest::Height(h), slope);
    let tan = f64::tan(slope.to_radians());
    for j in 0..21 {
        let d = (j as f64 - 10.0).abs();
        let want = 100.0 + (h - d * tan).max(0.0);
        assert!(
            (dem.get(20, j) - want).abs() < 1e-9,
            "row {j}: {} vs {want}",
            dem.get(20, j)
        );
    }
    // The flanks fall at the wall slope.
    assert!(((dem.get(20, 11) - dem.get(20, 12)) - tan).abs() < 1e-9);
    // Volume: the 30 m prism of section h²/tan plus the two half-cones at the ends, to the
    // grid's sampling of them (one cell in each direction: a few m³).
    let exact = h * h / tan * 30.0 + std::f64::consts::PI * (h / tan).powi(2) * h / 3.0;
    assert!((vol - exact).abs() < 0.1 * exact, "{vol} vs {exact}");
    // A crest from z: 103 m to 105 m along the line, linear in between.
    let mut dem = Raster::filled(g, 100.0);
    burn_dam(&mut dem, &line, Crest::Elevation(&[103.0, 105.0]), 30.0);
    // The line's own cell takes the highest crest sampled in it: within half a cell's rise
    // (2 m over 30 m, half of a 1 m cell) of the crest at its centre.
    assert!(
        (dem.get(20, 10) - 104.0).abs() <= 1.0 / 30.0 + 1e-9,
        "{}",
        dem.get(20, 10)
    );
    let t30 = f64::tan(30f64.to_radians());
    assert!((dem.get(20, 11) - (104.0 - t30)).abs() < 1e-9);
}

#[test]
fn a_high_dam_holds_the_flow_and_a_low_one_is_overtopped() {
    let d = tempfile::tempdir().unwrap();
    let free = load(d.path(), "");
    let out = run(&free);
    // The dam stands 40 m before the free flow's end, on a cell centre, across the whole width
    // (y ±30 m).
    let x_free = reach_x(&free, &out, 0.01);
    let x_dam = ((x_free - 40.0) / 5.0).floor() * 5.0 + 2.5;
    assert!(
        x_free > x_dam + 30.0,
        "the free flow must pass the dam's place x = {x_dam} by far: it ends at {x_free}"
    );
    let f = write(d.path(), "dam.geojson", &line_across(x_dam, 29.0, None));
    let dam =
        |h: f64| format!("[[dam]]\nlines = \"{f}\"\nheight_m = {h}\nslope_attribute = \"slope\"\n");
    // 30 m: more than the flow's depth plus its kinetic head u²/2g (speeds below 20 m/s there).
    let high = load(d.path(), &dam(30.0));
    assert!(high.dams[0].volume_m3 > 0.0);
    let out_high = run(&high);
    // No cell beyond the crest's cells (x_dam ± half a cell) is reached.
    let x_high = reach_x(&high, &out_high, 0.01);
    assert!(
        x_high <= x_dam,
        "a 30 m dam at x = {x_dam} leaks: flow reached x = {x_high}"
    );
    let low = load(d.path(), &dam(0.3));
    let out_low = run(&low);
    let x_low = reach_x(&low, &out_low, 0.01);
    assert!(
        x_low > x_dam + 10.0,
        "a 0.3 m dam at x = {x_dam} holds the flow: it reached x = {x_low}"
    );
}

#[test]
fn a_forest_shortens_the_runout_and_conserves_mass() {
    let d = tempfile::tempdir().unwrap();
    let free = load(d.path(), "");
    let forest_poly = r#"{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}, "geometry": {"type": "Polygon", "coordinates": [[[100, -40], [600, -40], [600, 40], [100, 40], [100, -40]]]}}]}"#;
    let f = write(d.path(), "forest.geojson", forest_poly);
    let forest = load(
        d.path(),
        &format!("[[resistance]]\nareas = \"{f}\"\nc_res = 0.05\n"),
    );
    assert!(forest.resistance.is_some() && free.resistance.is_none());
    let (a, b) = (run(&free), run(&forest));
    let runout = |sc: &Scene, o: &Outcome| {
        measure::runout_m(sc, &measure::affected_mask(o, 1.0)).expect("a runout")
    };
    let (r0, r1) = (runout(&free, &a), runout(&forest, &b));
    // At least two cells shorter: more than the grid's resolution of a runout.
    assert!(r1 < r0 - 10.0, "runout with forest {r1} m, without {r0} m");
    // A forest destroyed by any flow (speed above 0.1 m/s) does nothing.
    let gone = load(
        d.path(),
        &format!("[[resistance]]\nareas = \"{f}\"\nc_res = 0.05\ndestroy_speed_m_s = 0.1\n"),
    );
    let c = run(&gone);
    let r2 = runout(&gone, &c);
    // To one cell: a front slower than 0.1 m/s could still feel a (vanishing) drag.
    assert!(
        (r2 - r0).abs() <= 5.0,
        "destroyed forest: runout {r2} m, none {r0} m"
    );
}

/// Writes the plane scene with `extra` and returns the error of loading it.
fn err_of(dir: &Path, extra: &str) -> String {
    let p = dir.join("bad.toml");
    std::fs::write(&p, format!("{PLANE}\n{extra}\n")).unwrap();
    match load_scene(&p, &[]) {
        Ok(_) => panic!("accepted:\n{extra}"),
        Err(e) => {
            let m = e.to_string();
            assert!(m.contains("bad.toml"), "no file named: {m}");
            m
        }
    }
}

#[test]
fn bad_forests_and_dams_are_refused_with_the_key() {
    let d = tempfile::tempdir().unwrap();
    let flat = write(
        d.path(),
        "flat.geojson",
        r#"{"type": "Feature", "properties": {}, "geometry": {"type": "Polygon", "coordinates": [[[200, 0], [210, 0], [220, 0], [200, 0]]]}}"#,
    );
    let m = err_of(d.path(), &format!("[[resistance]]\nareas = \"{flat}\"\n"));
    assert!(
        m.contains("resistance.areas") && m.contains("flat.geojson"),
        "{m}"
    );

    let l2 = write(d.path(), "l2.geojson", &line_across(300.0, 20.0, None));
    let m = err_of(
        d.path(),
        &format!("[[dam]]\nlines = \"{l2}\"\nslope_deg = 45.0\n"),
    );
    assert!(
        m.contains("2-D line") && m.contains("height_m") && m.contains("l2.geojson"),
        "{m}"
    );

    let m = err_of(
        d.path(),
        &format!("[[dam]]\nlines = \"{l2}\"\nheight_m = -2.0\nslope_deg = 45.0\n"),
    );
    assert!(m.contains("dam.height_m"), "{m}");

    for s in [0.0, 90.0, 120.0] {
        let m = err_of(
            d.path(),
            &format!("[[dam]]\nlines = \"{l2}\"\nheight_m = 2.0\nslope_deg = {s}\n"),
        );
        assert!(m.contains("dam.slope_deg") && m.contains("(0, 90)"), "{m}");
    }

    let out = write(
        d.path(),
        "out.geojson",
        &line_across(5000.0, 20.0, Some(10.0)),
    );
    let m = err_of(
        d.path(),
        &format!("[[dam]]\nlines = \"{out}\"\nslope_deg = 45.0\n"),
    );
    assert!(
        m.contains("outside the DEM") && m.contains("out.geojson"),
        "{m}"
    );

    let m = err_of(
        d.path(),
        &format!("[[dam]]\nlines = \"{l2}\"\nheight_m = 2.0\nslope = 45.0\n"),
    );
    assert!(m.contains("slope"), "{m}");
}

#[test]
fn impossible_geometry_is_refused_naming_the_key_and_the_vertex() {
    let d = tempfile::tempdir().unwrap();
    // A 3-D crest 50 km up: a wrong unit or datum, not a 1.5e9 m³ dam.
    let high = write(
        d.path(),
        "high.geojson",
        &line_across(300.0, 20.0, Some(50_000.0)),
    );
    let m = err_of(
        d.path(),
        &format!("[[dam]]\nlines = \"{high}\"\nslope_deg = 45.0\n"),
    );
    assert!(
        m.contains("high.geojson") && m.contains("vertex 0") && m.contains("100 m above"),
        "{m}"
    );
    // Non-finite release vertices (TOML's nan and inf) and thalweg points.
    for (bad, key) in [
        ("nan", "release.polygon"),
        ("inf", "release.polygon"),
        ("-inf", "release.polygon"),
    ] {
        let p = d.path().join("bad.toml");
        let text = PLANE.replace(
            "[[10.0, -20.0], [40.0, -20.0]",
            &format!("[[10.0, -20.0], [{bad}, -20.0]"),
        );
        assert_ne!(text, PLANE);
        std::fs::write(&p, text).unwrap();
        let m = load_scene(&p, &[]).err().map(|e| e.to_string());
        let m = m.unwrap_or_else(|| panic!("{bad} vertex accepted"));
        assert!(m.contains(key) && m.contains("point 1"), "{m}");
    }
    let m = err_of(
        d.path(),
        "[output]\nthalweg_line = [[10.0, 0.0], [nan, 0.0], [300.0, 0.0]]\n",
    );
    assert!(
        m.contains("output.thalweg_line") && m.contains("point 1"),
        "{m}"
    );
    // Two erodible bands from one elevation: their order in the file would pick the depth.
    let m = err_of(
        d.path(),
        "[erodible]\nbands = [{ above_m = 50.0, depth_m = 2.0 }, { above_m = 50.0, depth_m = 0.1 }]\n",
    );
    assert!(
        m.contains("erodible.bands") && m.contains("above_m = 50"),
        "{m}"
    );
}
