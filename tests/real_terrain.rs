//! The real Kontertal path (configs/avakot.toml) runs to its stop rule with a physically
//! plausible outcome and a closed mass balance.

use std::path::Path;

use granava::config::load_scene;
use granava::measure;
use granava::solver::{RunOptions, StopReason, run};

#[test]
fn avakot_runs_to_its_stop_rule_plausibly() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/avakot.toml");
    let (sf, sc) = load_scene(&p, &[]).unwrap();
    let out = run(&sc, &RunOptions::default(), &mut ()).unwrap();
    assert_ne!(
        out.stop_reason,
        StopReason::TEnd,
        "the flow did not stop by t_end"
    );
    assert!(
        out.budget.rel_error() < 1e-12,
        "mass balance {}",
        out.budget.rel_error()
    );
    assert!(out.budget.outflow_m3 == 0.0, "material left the DEM");
    // 15,200 m² released 1 m slope-normal on ~35–40° slopes: 1.2–1.35 × 15,200 m³ per horizontal area.
    assert!(out.budget.released_m3 > 15_200.0 * 1.15 && out.budget.released_m3 < 15_200.0 * 1.45);
    let mask = measure::affected_mask(&out, sf.output.pressure_threshold_kpa);
    let runout = measure::runout_m(&sc, &mask).expect("runout along the thalweg");
    // AvaFrame's com1DFA (samosAT) gives 1,565 m on this path. Along the thalweg the slope is
    // still 21° at 1,400 m and 12° at 1,500 m; the valley floor (< 3°) begins at ~1,540 m
    // (z ≈ 1,078 m) and the thalweg ends at 2,176 m. A Voellmy run in the usual parameter range
    // must reach the valley floor and stop on it.
    assert!((1_450.0..2_100.0).contains(&runout), "runout {runout} m");
    // Dense-snow avalanches of this size reach 30–60 m/s; AvaFrame gives 39.7 m/s.
    assert!(
        (25.0..70.0).contains(&out.max_speed_m_s),
        "max speed {}",
        out.max_speed_m_s
    );
    assert!(
        out.max_depth_m > 1.0 && out.max_depth_m < 25.0,
        "max depth {}",
        out.max_depth_m
    );
    let alpha = measure::runout_angle_deg(&sc, &mask, runout).unwrap();
    assert!((25.0..40.0).contains(&alpha), "runout angle {alpha}°");
}

/// avaKot's scene in a temp folder with its thalweg given by `thalweg` (a TOML line for
/// `[output]`), the data paths made absolute.
fn avakot_with_thalweg(dir: &Path, thalweg: &str) -> std::path::PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("configs/avakot.toml")).unwrap();
    let data = root.join("data").to_string_lossy().into_owned();
    let text = text.replace("\"../data/", &format!("\"{data}/")).replace(
        &format!("thalweg = \"{data}/avaKot/LINES/path_aimec.shp\""),
        thalweg,
    );
    let p = dir.join("scene.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// The shipped thalweg's vertices.
fn avakot_thalweg() -> Vec<(f64, f64)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let (lines, _) =
        granava::io::read_lines(&root.join("data/avaKot/LINES/path_aimec.shp")).unwrap();
    lines[0].points.clone()
}

fn inline(points: &[(f64, f64)]) -> String {
    let v: Vec<String> = points.iter().map(|(x, y)| format!("[{x}, {y}]")).collect();
    format!("thalweg_line = [{}]", v.join(", "))
}

fn geojson_lines(parts: &[&[(f64, f64)]]) -> String {
    let features: Vec<serde_json::Value> = parts
        .iter()
        .map(|p| {
            let coords: Vec<[f64; 2]> = p.iter().map(|&(x, y)| [x, y]).collect();
            serde_json::json!({
                "type": "Feature",
                "properties": {},
                "geometry": { "type": "LineString", "coordinates": coords },
            })
        })
        .collect();
    serde_json::json!({ "type": "FeatureCollection", "features": features }).to_string()
}

/// A thalweg measures the same however it was digitised: drawn bottom-up it is turned
/// downhill (by the DEM's elevation at its ends), split into two features that meet it is
/// joined in order; the distances along it are the shipped line's. (On the main before this,
/// the bottom-up line gave the runout from the valley floor and the split one only its first
/// part.)
#[test]
fn a_thalweg_is_measured_downhill_and_whole_however_it_was_drawn() {
    let d = tempfile::tempdir().unwrap();
    let pts = avakot_thalweg();
    let (_, shipped) = load_scene(&avakot_with_thalweg(d.path(), &inline(&pts)), &[]).unwrap();
    let s0 = shipped.thalweg_s.clone().unwrap();
    let same = |sc: &granava::scene::Scene, what: &str| {
        let s = sc.thalweg_s.as_ref().unwrap();
        let worst = s
            .iter()
            .zip(&s0)
            .filter(|(a, b)| a.is_finite() || b.is_finite())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "{what}: distances differ by up to {worst} m");
    };
    let mut rev = pts.clone();
    rev.reverse();
    let (_, sc) = load_scene(&avakot_with_thalweg(d.path(), &inline(&rev)), &[]).unwrap();
    same(&sc, "bottom-up");
    let k = pts.len() / 2;
    let (a, b) = (&pts[..=k], &pts[k..]);
    std::fs::write(d.path().join("two.geojson"), geojson_lines(&[a, b])).unwrap();
    let thalweg = format!(
        "thalweg = {:?}",
        d.path().join("two.geojson").to_string_lossy()
    );
    let (_, sc) = load_scene(&avakot_with_thalweg(d.path(), &thalweg), &[]).unwrap();
    same(&sc, "two parts");
    // The parts in the other order, the second drawn backwards: the same line.
    let mut b_rev = b.to_vec();
    b_rev.reverse();
    std::fs::write(d.path().join("two.geojson"), geojson_lines(&[&b_rev, a])).unwrap();
    let (_, sc) = load_scene(&avakot_with_thalweg(d.path(), &thalweg), &[]).unwrap();
    same(&sc, "two parts, reordered");
}

/// Parts that do not meet, and a thalweg wholly outside the DEM, are refused with the reason.
#[test]
fn a_thalweg_that_cannot_be_measured_along_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let pts = avakot_thalweg();
    let k = pts.len() / 2;
    let far: Vec<(f64, f64)> = pts[k..].iter().map(|&(x, y)| (x + 500.0, y)).collect();
    std::fs::write(
        d.path().join("gap.geojson"),
        geojson_lines(&[&pts[..=k], &far]),
    )
    .unwrap();
    let thalweg = format!(
        "thalweg = {:?}",
        d.path().join("gap.geojson").to_string_lossy()
    );
    let e = load_scene(&avakot_with_thalweg(d.path(), &thalweg), &[])
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("output.thalweg") && e.contains("do not join"),
        "{e}"
    );
    let away: Vec<(f64, f64)> = pts.iter().map(|&(x, y)| (x + 1.0e5, y)).collect();
    let e = load_scene(&avakot_with_thalweg(d.path(), &inline(&away)), &[])
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("outside the DEM"), "{e}");
}
