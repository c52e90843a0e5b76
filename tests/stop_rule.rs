//! Runs end at rest (issue #33, item 1): the default stop rule ends a run when the moving volume
//! (cells faster than the stop speed) falls below 0.1 % of the volume in the domain; a run that
//! ends on a limit with more than 1 % moving says so, in `summary.json`, on stderr and in the
//! ensemble's and the calibration's reports; the rule's keys are checked.

use crate::common;

use common::{granava, root};
use std::path::Path;

use granava::config::load_scene;
use granava::measure;
use granava::scene::StopRule;
use granava::solver::{RunOptions, StopReason, run};

/// The scene files under configs/ (the ensembles, calibrations and coverage studies name one).
fn shipped_scenes() -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(root().join("configs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.ends_with(".toml")
                && !["calibrate-", "hazard-", "coverage-"]
                    .iter()
                    .any(|k| n.starts_with(k))
        })
        .collect();
    v.sort();
    v
}

/// Runout (m, None without a thalweg) and affected area (m²) of a scene with overrides.
fn run_measured(
    p: &Path,
    ov: &[(String, toml::Value)],
) -> (granava::solver::Outcome, Option<f64>, f64) {
    let (sf, sc) = load_scene(p, ov).unwrap();
    let out = run(&sc, &RunOptions::default(), &mut ()).unwrap();
    let mask = measure::affected_mask(&out, sf.output.pressure_threshold_kpa);
    let runout = measure::runout_m(&sc, &mask);
    let area = measure::affected_area_m2(&sc, &mask);
    (out, runout, area)
}

/// Every shipped scene comes to rest by its own stop rule well within `t_end_s`, and running on
/// to twice the time it stopped at moves its runout by less than one cell and its affected area
/// by less than 1 %: the stop ends the avalanche, not the numerics.
#[test]
fn every_shipped_scene_rests_and_running_on_moves_nothing() {
    let scenes = shipped_scenes();
    assert!(scenes.len() >= 8, "scenes found: {scenes:?}");
    for p in scenes {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let (_, sc) = load_scene(&p, &[]).unwrap();
        let (out, runout, area) = run_measured(&p, &[]);
        assert!(
            matches!(out.stop_reason, StopReason::AtRest | StopReason::Deposited),
            "{name}: stopped on {:?} at {} s with {:.2} % moving",
            out.stop_reason,
            out.simulated_time_s,
            100.0 * out.moving_fraction()
        );
        assert!(!out.unfinished(sc.numerics.stop), "{name}");
        assert!(
            out.moving_fraction() < sc.numerics.stop_moving_fraction
                || out.stop_reason == StopReason::Deposited
        );
        let t_on = 2.0 * out.simulated_time_s;
        let ov = vec![
            (
                "numerics.stop".to_string(),
                toml::Value::String("time".into()),
            ),
            ("numerics.t_end_s".to_string(), toml::Value::Float(t_on)),
            ("numerics.stop_time_s".to_string(), toml::Value::Float(t_on)),
        ];
        let (on, runout_on, area_on) = run_measured(&p, &ov);
        assert_eq!(on.stop_reason, StopReason::Time, "{name}");
        let dx = sc.dem.geom.cell;
        match (runout, runout_on) {
            (Some(a), Some(b)) => assert!(
                (a - b).abs() < dx,
                "{name}: runout {a:.1} m at rest, {b:.1} m at {t_on:.0} s (cell {dx} m)"
            ),
            (None, None) => {}
            (a, b) => panic!("{name}: runout {a:?} at rest, {b:?} run on"),
        }
        assert!(
            (area_on - area).abs() < 0.01 * area,
            "{name}: affected area {area:.0} m² at rest, {area_on:.0} m² at {t_on:.0} s"
        );
    }
}

use common::PLANE_SCENE as PLANE;

fn load_err(numerics: &str) -> String {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("scene.toml");
    std::fs::write(&p, format!("{PLANE}\n[numerics]\n{numerics}\n")).unwrap();
    match load_scene(&p, &[]) {
        Ok(_) => panic!("accepted: {numerics}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn the_stop_rule_keys_are_checked() {
    for (text, key) in [
        ("stop_speed_m_s = 0.0", "numerics.stop_speed_m_s"),
        ("stop_speed_m_s = -0.5", "numerics.stop_speed_m_s"),
        (
            "stop_moving_fraction = 0.0",
            "numerics.stop_moving_fraction",
        ),
        (
            "stop_moving_fraction = 1.0",
            "numerics.stop_moving_fraction",
        ),
        (
            "stop_moving_fraction = 1.5",
            "numerics.stop_moving_fraction",
        ),
        (
            "stop = \"time\"\nstop_time_s = 700.0\nt_end_s = 600.0",
            "numerics.t_end_s",
        ),
        ("stop = \"time\"", "numerics.stop_time_s"),
        ("stop_time_s = 100.0", "numerics.stop_time_s"),
        ("stop_speeds = 0.2", "stop_speeds"),
    ] {
        let m = load_err(text);
        assert!(m.contains(key), "{text}: {m}");
        assert!(m.contains("scene.toml"), "{text}: {m}");
    }
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("scene.toml");
    std::fs::write(
        &p,
        format!("{PLANE}\n[numerics]\nstop = \"time\"\nstop_time_s = 5.0\n"),
    )
    .unwrap();
    let (_, sc) = load_scene(&p, &[]).unwrap();
    assert_eq!(sc.numerics.stop, StopRule::Time);
    let out = run(&sc, &RunOptions::default(), &mut ()).unwrap();
    assert_eq!(out.stop_reason, StopReason::Time);
    assert!(
        (out.simulated_time_s - 5.0).abs() < 1e-9,
        "{}",
        out.simulated_time_s
    );
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// A run cut off by `t_end_s` while the avalanche still runs says so on stderr and in
/// summary.json; the same run to rest does not; a stop at a stated time was asked for and is
/// not a warning.
#[test]
fn a_run_ended_on_a_limit_while_moving_says_so() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("plane.toml");
    std::fs::write(&scene, PLANE).unwrap();
    let go = |out: &str, sets: &[&str]| {
        let mut c = granava();
        c.args(["-q", "run"])
            .arg(&scene)
            .arg("--out")
            .arg(d.path().join(out));
        for s in sets {
            c.args(["--set", s]);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        (
            String::from_utf8_lossy(&o.stderr).into_owned(),
            summary(&d.path().join(out)),
        )
    };
    let (err, s) = go("cut", &["numerics.t_end_s=4"]);
    assert_eq!(s["stop_reason"], "t_end");
    let frac = s["moving_fraction"].as_f64().unwrap();
    assert!(frac > 0.5, "moving fraction {frac} at 4 s");
    assert!(s["moving_volume_m3"].as_f64().unwrap() > 0.0);
    assert!(
        err.contains("UNFINISHED") && err.contains("numerics.t_end_s"),
        "{err}"
    );
    let w = s["warnings"].as_array().unwrap();
    assert!(
        w.iter().any(|w| w.as_str().unwrap().contains("UNFINISHED")),
        "{w:?}"
    );

    let (err, s) = go("rest", &[]);
    assert_eq!(s["stop_reason"], "at_rest");
    assert!(s["moving_fraction"].as_f64().unwrap() < 0.001);
    assert!(!err.contains("UNFINISHED"), "{err}");
    assert_eq!(s["stop_speed_m_s"].as_f64().unwrap(), 0.1);

    let (err, s) = go("snap", &["numerics.stop=time", "numerics.stop_time_s=4"]);
    assert_eq!(s["stop_reason"], "time");
    assert!(!err.contains("UNFINISHED"), "{err}");
}

/// An ensemble whose members are cut off while moving counts them in its report and on stderr,
/// and marks each in members.csv; their maps still count (status ok).
#[test]
fn an_ensemble_counts_its_unfinished_members() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("plane.toml");
    std::fs::write(&scene, format!("{PLANE}\n[numerics]\nt_end_s = 4.0\n")).unwrap();
    let ens = d.path().join("ens.toml");
    std::fs::write(
        &ens,
        format!(
            "scene = {:?}\nmembers = 4\nseed = 3\n[[input]]\nname = \"friction.mu\"\ndist = {{ dist = \"uniform\", min = 0.25, max = 0.35 }}\n[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [0.01]\n",
            scene.to_str().unwrap()
        ),
    )
    .unwrap();
    let out = d.path().join("out");
    let o = granava()
        .args(["-q", "hazard"])
        .arg(&ens)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("UNFINISHED") && err.contains("4 of 4"),
        "{err}"
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("UNFINISHED") && report.contains("4 of 4"),
        "{report}"
    );
    let members = std::fs::read_to_string(out.join("members.csv")).unwrap();
    assert_eq!(members.matches("unfinished:").count(), 4, "{members}");
}
