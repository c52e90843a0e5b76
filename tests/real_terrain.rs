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
