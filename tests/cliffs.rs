//! Cliffs (issue #33, item 8): on beds steeper than about 60° the depth-averaged equations do
//! not hold (docs/MODEL.md, "Cliffs"), and the slope-parallel speed of the few cells there,
//! u_h √(1 + tan²θ) of a horizontal speed u_h, is the run's maximum. `summary.json` reports
//! beside each maximum its 99.9th percentile over the reached cells and the maximum's cell and
//! bed slope.
//!
//! A wide flow on a 35° plane passes over a rock step: a wedge that rises gently downslope and
//! ends in a face of about 75°, narrow across the slope. The maximum speed must sit on (or just
//! below) the face, on a bed steeper than 60°, and the 99.9th percentile must barely move when
//! the step is taken away while the maximum moves a lot.

use crate::common;

use common::granava;
use granava::measure::{self, CLIFF_SLOPE_DEG};
use granava::physics::Friction;
use granava::scene::Order;
use granava::solver::{Outcome, RunOptions, run};
use granava::terrain::{GridGeom, Raster};
use granava::verify::scene_on;

const DX: f64 = 5.0;
/// Cells along the fall line (x, descending) and across (y).
const NX: usize = 200;
const NY: usize = 400;
const PLANE_DEG: f64 = 35.0;
/// The step: its face from x = FACE_X to FACE_X + FACE_W (m) drops FACE_H (m) more than the
/// plane at y = 0, and the wedge above it rises over WEDGE_L (m); across the slope it tapers as
/// cos²(πy/2b) within |y| < b = HALF_WIDTH.
const FACE_X: f64 = 300.0;
const FACE_W: f64 = 10.0;
const FACE_H: f64 = 35.0;
const BENCH_L: f64 = 150.0;
const HALF_WIDTH: f64 = 40.0;

fn geom() -> GridGeom {
    GridGeom::new(NX, NY, 0.0, -(NY as f64) * DX / 2.0, DX)
}

/// Height (m) of the bed above the plane at (x, y): the step lowers it by up to FACE_H over
/// the face, and the bench below the face (gentler than the plane) rises back to the plane
/// over BENCH_L.
fn step(x: f64, y: f64) -> f64 {
    if y.abs() >= HALF_WIDTH {
        return 0.0;
    }
    let across = (std::f64::consts::FRAC_PI_2 * y / HALF_WIDTH).cos().powi(2);
    let along = if (FACE_X..FACE_X + FACE_W).contains(&x) {
        (x - FACE_X) / FACE_W
    } else if (FACE_X + FACE_W..FACE_X + FACE_W + BENCH_L).contains(&x) {
        1.0 - (x - FACE_X - FACE_W) / BENCH_L
    } else {
        0.0
    };
    -FACE_H * across * along
}

fn dem(cliff: bool) -> Raster<f64> {
    let g = geom();
    let tan = PLANE_DEG.to_radians().tan();
    let data = (0..g.len())
        .map(|c| {
            let (x, y) = g.center(c % g.ncols, c / g.ncols);
            let z = 1000.0 - x * tan;
            if cliff { z + step(x, y) } else { z }
        })
        .collect();
    Raster { geom: g, data }
}

/// The run on the plane with or without the step: 2 m released over x ∈ [20, 70] m across
/// most of the width.
fn outcome(cliff: bool) -> (Raster<f64>, Outcome, f64) {
    let d = dem(cliff);
    let g = d.geom.clone();
    let rel = (0..g.len())
        .map(|c| {
            let (x, y) = g.center(c % g.ncols, c / g.ncols);
            if (20.0..70.0).contains(&x) && y.abs() < 950.0 {
                2.0
            } else {
                0.0
            }
        })
        .collect();
    let sc = scene_on(
        d.clone(),
        rel,
        Friction::Voellmy {
            mu: 0.2,
            xi: 1000.0,
        },
        Order::Second,
        45.0,
    );
    let out = run(&sc, &RunOptions::default(), &mut ()).expect("run failed");
    (d, out, sc.front_depth_m)
}

/// The reached cells (as `summary.json` counts them), the maximum and percentile of the peak
/// speed, and the number of cells steeper than 60°.
fn figures(cliff: bool) -> (usize, measure::Extremes, usize) {
    let (d, out, front) = outcome(cliff);
    let reached = measure::reached_mask(&out, front);
    let e = measure::extremes(&d, &out.peak_speed, &reached);
    let p = measure::extremes(&d, &out.peak_pressure_kpa, &reached);
    println!(
        "peak pressure: max {:.0} kPa at {:?}, p99.9 {:.0} kPa",
        p.max,
        p.cell,
        p.high.unwrap_or(f64::NAN)
    );
    assert_eq!(e.max, out.max_speed_m_s, "the maximum is the run's");
    let steep = (0..d.geom.len())
        .filter(|c| measure::slope_deg(&d, c % NX, c / NX) > CLIFF_SLOPE_DEG)
        .count();
    let n = reached.iter().filter(|r| **r).count();
    println!(
        "step {cliff}: {n} reached cells, {steep} cells > 60°, max {:.2} m/s at {:?}, p99.9 {:.2} m/s",
        e.max,
        e.cell,
        e.high.unwrap_or(f64::NAN),
    );
    (n, e, steep)
}

#[test]
fn the_maximum_sits_on_the_cliff_and_the_percentile_ignores_it() {
    let (n, with, steep) = figures(true);
    let (_, without, flat) = figures(false);
    assert!(
        steep > 0 && flat == 0,
        "{steep} cliff cells with the step, {flat} without"
    );
    // The maximum is on the face (or the cell just below it), on a bed steeper than 60°.
    let c = with.cell.as_ref().expect("a maximum");
    assert!(c.slope_deg > CLIFF_SLOPE_DEG, "{c:?}");
    assert!(
        (FACE_X - DX..=FACE_X + FACE_W + DX).contains(&c.x) && c.y.abs() < HALF_WIDTH,
        "{c:?}"
    );
    let (p_with, p_without) = (with.high.expect("reached"), without.high.expect("reached"));
    assert!(p_with <= with.max && p_without <= without.max);
    // The step's steep cells (the face and the bench's flanks beside it, a few dozen) are
    // fewer than 0.1 % of the reached cells, so the 99.9th percentile is an order statistic of
    // the flow away from the face and must move by a small part of what the maximum moves:
    // at most a tenth, and under 5 % of its value. This can fail: on half the width (26,000
    // reached cells, the step's fast cells then about 0.15 %) the percentile lands on them,
    // 30.6 m/s, and moves by 6.2 m/s against the maximum's 28.1 m/s.
    let (dmax, dp) = ((with.max - without.max).abs(), (p_with - p_without).abs());
    println!(
        "{n} reached cells: the maximum moves by {dmax:.2} m/s, the 99.9th percentile by {dp:.2} m/s"
    );
    assert!(
        dmax > 0.3 * without.max,
        "the step must make the maximum: {dmax}"
    );
    assert!(
        dp <= 0.1 * dmax && dp < 0.05 * p_without,
        "{dp} against {dmax}"
    );
}

#[test]
fn quantile_of_a_hand_computed_case() {
    // Hyndman & Fan's rule 8 on 1, …, 2000: h = (2000 + 1/3)·0.999 + 1/3 = 1998.666 33…, and
    // x₍⌊h⌋₎ + (h − ⌊h⌋)(x₍⌊h⌋+1₎ − x₍⌊h⌋₎) is h itself where x_k = k.
    let v = (1..=2000).rev().map(f64::from);
    assert!(
        (measure::quantile(v, measure::HIGH_QUANTILE) - ((2000.0 + 1.0 / 3.0) * 0.999 + 1.0 / 3.0))
            .abs()
            < 1e-9
    );
    // 10, 20, 30, 40: h = (4 + 1/3)·0.5 + 1/3 = 2.5, halfway between 20 and 30.
    assert!((measure::quantile([40.0, 10.0, 30.0, 20.0], 0.5) - 25.0).abs() < 1e-12);
}

#[test]
fn run_reports_the_percentiles_and_where_the_maxima_are() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("plane.toml");
    std::fs::write(&scene, common::PLANE_SCENE).unwrap();
    let out = d.path().join("out");
    let st = granava()
        .args(["-q", "run"])
        .arg(&scene)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let num = |k: &str| {
        s[k].as_f64()
            .filter(|v| v.is_finite())
            .unwrap_or_else(|| panic!("{k}: {}", s[k]))
    };
    let (vmax, v999) = (num("max_speed_m_s"), num("p99_9_speed_m_s"));
    let (pmax, p999) = (num("max_pressure_kpa"), num("p99_9_pressure_kpa"));
    assert!(0.0 < v999 && v999 <= vmax, "{v999} {vmax}");
    assert!(0.0 < p999 && p999 <= pmax, "{p999} {pmax}");
    for k in ["max_speed_cell", "max_pressure_cell"] {
        let c = &s[k];
        for f in ["col", "row"] {
            assert!(c[f].as_u64().is_some(), "{k}.{f}: {c}");
        }
        for f in ["x", "y", "slope_deg"] {
            assert!(c[f].as_f64().is_some_and(f64::is_finite), "{k}.{f}: {c}");
        }
        // On the plane (35°), the transition or the flat runout: no cliff.
        assert!(c["slope_deg"].as_f64().unwrap() < 36.0, "{k}: {c}");
    }
    let line = String::from_utf8_lossy(&st.stdout);
    assert!(
        line.contains(&format!(
            "max speed {vmax:.1} m/s (99.9th percentile {v999:.1} m/s)"
        )),
        "{line}"
    );
}
