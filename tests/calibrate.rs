//! `granava calibrate`: bad calibration files give one clear error naming the key; Nelder–Mead
//! recovers the friction of the Gongen-dake synthetic twin; the trace holds one row per
//! evaluation.
//!
//! Recovery tolerance, stated from the sensitivity of the outputs at the truth
//! (φ′ = 0.05, δ = 3.0°, 10 m cells): δ ± 0.5° moves the runout by 40 m (four cells) and the
//! soft CSI by 0.012; φ′ ± 10 % moves the runout by 10–20 m (one to two cells). So a found
//! point with φ′ within 10 % and δ within 0.3° is one the observations single out.

use crate::common;
use common::{calib, granava, load_calib_err as load_err, read_csv, root};

use granava::calibrate::Calibration;

const PHI: &str = "[[parameter]]\nname = \"friction.phi_prime\"\n";

#[test]
fn unknown_parameter_name_is_named() {
    let e = load_err("[[parameter]]\nname = \"friction.phi_primo\"\nmin = 0.02\nmax = 0.1\n");
    assert!(e.contains("friction.phi_primo"), "{e}");
    assert!(e.contains("does not accept"), "{e}");
    let e = load_err("[[parameter]]\nname = \"frictio.mu\"\nmin = 0.1\nmax = 0.2\n");
    assert!(e.contains("frictio.mu"), "{e}");
}

#[test]
fn min_not_below_max_is_named() {
    for (lo, hi) in [(0.1, 0.1), (0.1, 0.05)] {
        let e = load_err(&format!("{PHI}min = {lo}\nmax = {hi}\n"));
        assert!(e.contains("friction.phi_prime"), "{e}");
        assert!(e.contains("min must be less than max"), "{e}");
    }
    let e = load_err(&format!("{PHI}min = 0.02\nmax = inf\n"));
    assert!(e.contains("finite"), "{e}");
}

#[test]
fn bound_outside_physical_range_is_named() {
    for lo in ["0.0", "-0.01"] {
        let e = load_err(&format!("{PHI}min = {lo}\nmax = 0.1\n"));
        assert!(e.contains("friction.phi_prime"), "{e}");
        assert!(
            e.contains(&format!("min = {}", lo.trim_end_matches(".0"))),
            "{e}"
        );
        assert!(e.contains("outside the physical range"), "{e}");
    }
    let e = load_err("[[parameter]]\nname = \"friction.delta_deg\"\nmin = 1.0\nmax = 70.0\n");
    assert!(
        e.contains("friction.delta_deg") && e.contains("max = 70"),
        "{e}"
    );
}

#[test]
fn other_bad_input() {
    let e = load_err(&format!("{PHI}min = 0.02\nmax = 0.1\nstart = 0.5\n"));
    assert!(e.contains("start"), "{e}");
    let e = load_err("");
    assert!(e.contains("[[parameter]]"), "{e}");
    let e = load_err(&format!(
        "{PHI}min = 0.02\nmax = 0.1\n[optimiser]\nmethd = \"nelder_mead\"\n"
    ));
    assert!(e.contains("methd"), "{e}");
    let e = load_err(&format!(
        "{PHI}min = 0.02\nmax = 0.1\n[optimiser]\nmax_evaluations = 1\n"
    ));
    assert!(e.contains("max_evaluations"), "{e}");
}

#[test]
fn missing_site_is_named() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("calib.toml");
    std::fs::write(
        &p,
        format!("site = \"nowhere/site.toml\"\n{PHI}min = 0.02\nmax = 0.1\n"),
    )
    .unwrap();
    let e = Calibration::load(&p).unwrap_err().to_string();
    assert!(e.contains("`site`") && e.contains("nowhere"), "{e}");
    // Through the CLI: a failure exit and the message on stderr.
    let o = granava()
        .args(["calibrate"])
        .arg(&p)
        .arg("--out")
        .arg(d.path().join("out"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("`site`"), "{err}");
}

#[test]
fn nelder_mead_recovers_the_gongen_twin() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("out");
    let cfg = root().join("configs/calibrate-gongen-dry-twin.toml");
    let o = granava()
        .args(["-q", "calibrate"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let best: toml::Table =
        toml::from_str(&std::fs::read_to_string(out.join("best.toml")).unwrap()).unwrap();
    let ov = best["overrides"].as_table().unwrap();
    let phi = ov["friction.phi_prime"].as_float().unwrap();
    let delta = ov["friction.delta_deg"].as_float().unwrap();
    assert!((phi - 0.05).abs() <= 0.1 * 0.05, "φ′ = {phi}, truth 0.05");
    assert!((delta - 3.0).abs() <= 0.3, "δ = {delta}°, truth 3.0°");
    // The scene-table form holds the same values.
    let sc = best["scene"]["friction"].as_table().unwrap();
    assert_eq!(sc["phi_prime"].as_float(), Some(phi));
    // The trace: one row per simulation, the best among them.
    let (h, rows) = read_csv(&out.join("trace.csv"));
    assert_eq!(h[0], "index");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains(&format!("simulations: {}", rows.len())),
        "{report}"
    );
    assert!(rows.len() <= 80);
    for f in ["objective.png", "best_map.png", "calibration.resolved.toml"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
}

#[test]
fn trace_has_one_row_per_evaluation() {
    let d = tempfile::tempdir().unwrap();
    let p = calib(
        d.path(),
        &format!(
            "{PHI}min = 0.03\nmax = 0.08\n[[parameter]]\nname = \"friction.delta_deg\"\nmin = 2.0\nmax = 4.0\n[optimiser]\nmethod = \"particle_swarm\"\nparticles = 3\nmax_evaluations = 50\nseed = 7\n"
        ),
    );
    let out = d.path().join("out");
    let o = granava()
        .args(["-q", "calibrate"])
        .arg(&p)
        .arg("--out")
        .arg(&out)
        .args(["--max-evaluations", "7"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("7 simulations"), "{stdout}");
    let (h, rows) = read_csv(&out.join("trace.csv"));
    assert_eq!(
        &h[..3],
        ["index", "friction.phi_prime", "friction.delta_deg"]
    );
    assert_eq!(rows.len(), 7);
    let mut idx: Vec<usize> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    idx.sort();
    assert_eq!(idx, (0..7).collect::<Vec<_>>());
    let obj = h.iter().position(|c| c == "objective").unwrap();
    let status = h.iter().position(|c| c == "status").unwrap();
    for r in &rows {
        let phi: f64 = r[1].parse().unwrap();
        let delta: f64 = r[2].parse().unwrap();
        assert!(
            (0.03..=0.08).contains(&phi) && (2.0..=4.0).contains(&delta),
            "{r:?}"
        );
        let j: f64 = r[obj].parse().unwrap();
        assert!(j.is_finite() && j >= 0.0);
        assert_eq!(r[status], "ok");
    }
    // best.toml is accepted by the scene as --set overrides.
    let best: toml::Table =
        toml::from_str(&std::fs::read_to_string(out.join("best.toml")).unwrap()).unwrap();
    let sets: Vec<(String, toml::Value)> = best["overrides"]
        .as_table()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let scene = root().join("configs/gongen-dry.toml");
    granava::config::load_scene(&scene, &sets).unwrap();
}

/// The particle swarm's trace does not depend on the thread count, even when the budget ends
/// inside a batch: 3 particles and 7 simulations are the initial batch, one iteration and one
/// of the next batch's points. Compared byte for byte except `wall_s` (timing).
#[test]
fn swarm_trace_does_not_depend_on_threads() {
    let d = tempfile::tempdir().unwrap();
    let p = calib(
        d.path(),
        &format!(
            "{PHI}min = 0.03\nmax = 0.08\n[[parameter]]\nname = \"friction.delta_deg\"\nmin = 2.0\nmax = 4.0\n[optimiser]\nmethod = \"particle_swarm\"\nparticles = 3\nmax_evaluations = 7\nseed = 11\n"
        ),
    );
    let trace = |threads: &str| {
        let out = d.path().join(format!("out{threads}"));
        let o = granava()
            .args(["-q", "--threads", threads, "calibrate"])
            .arg(&p)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (h, rows) = read_csv(&out.join("trace.csv"));
        let wall = h.iter().position(|c| c == "wall_s").unwrap();
        let strip = |r: &[String]| -> Vec<String> {
            r.iter()
                .enumerate()
                .filter(|(i, _)| *i != wall)
                .map(|(_, v)| v.clone())
                .collect()
        };
        let mut lines = vec![strip(&h).join(",")];
        lines.extend(rows.iter().map(|r| strip(r).join(",")));
        lines
    };
    let (one, two) = (trace("1"), trace("2"));
    assert_eq!(one.len(), 8, "{one:#?}");
    // In index order, as recorded.
    for (k, line) in one[1..].iter().enumerate() {
        assert!(line.starts_with(&format!("{k},")), "{line}");
    }
    assert_eq!(one, two);
}

/// `trace.csv` without its wall-time column (the only one timing changes).
fn trace_no_wall(p: &std::path::Path) -> Vec<Vec<String>> {
    let (h, rows) = read_csv(p);
    let w = h.iter().position(|c| c == "wall_s").unwrap();
    rows.into_iter()
        .map(|mut r| {
            r.remove(w);
            r
        })
        .collect()
}

/// #38 item 12: a calibration interrupted by Ctrl-C says what it kept and how to carry on;
/// `--resume` replays the evaluations done and gives the uninterrupted run's results.
#[test]
fn an_interrupted_calibration_resumes_to_the_uninterrupted_result() {
    let t = tempfile::tempdir().unwrap();
    let p = calib(
        t.path(),
        &format!(
            "{PHI}min = 0.03\nmax = 0.08\n[[parameter]]\nname = \"friction.delta_deg\"\nmin = 2.0\nmax = 4.0\n[optimiser]\nmethod = \"particle_swarm\"\nparticles = 3\nmax_evaluations = 18\nseed = 7\n"
        ),
    );
    let (whole, cut) = (t.path().join("whole"), t.path().join("cut"));
    let o = granava()
        .args([
            "-q",
            "calibrate",
            p.to_str().unwrap(),
            "--out",
            whole.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let child = granava()
        .args([
            "-q",
            "calibrate",
            p.to_str().unwrap(),
            "--out",
            cut.to_str().unwrap(),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Interrupted once a few evaluations are recorded (the header line, then one a line).
    let records = cut.join("evaluations.jsonl");
    for _ in 0..1200 {
        let n = std::fs::read_to_string(&records).map_or(0, |t| t.lines().count());
        if n >= 5 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let o = child.wait_with_output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{e}");
    assert!(
        e.contains("evaluations done are kept in") && e.contains("--resume"),
        "{e}"
    );
    assert!(!cut.join("manifest.json").exists());
    let kept = std::fs::read_to_string(&records).unwrap().lines().count() - 1;
    assert!((4..18).contains(&kept), "{kept} evaluations kept");
    // A rerun without --resume would throw them away: refused, saying how to keep them.
    let o = granava()
        .args([
            "-q",
            "calibrate",
            p.to_str().unwrap(),
            "--out",
            cut.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && e.contains(&format!(
                "holds {kept} evaluations of an interrupted calibration"
            ))
            && e.contains("--resume")
            && e.contains("--force"),
        "{e}"
    );
    assert_eq!(
        std::fs::read_to_string(&records).unwrap().lines().count() - 1,
        kept
    );
    let o = granava()
        .args([
            "-q",
            "calibrate",
            p.to_str().unwrap(),
            "--out",
            cut.to_str().unwrap(),
            "--resume",
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains(&format!("resumed: {kept} evaluations replayed")),
        "{e}"
    );
    assert_eq!(
        trace_no_wall(&whole.join("trace.csv")),
        trace_no_wall(&cut.join("trace.csv"))
    );
    assert_eq!(
        std::fs::read_to_string(whole.join("best.toml")).unwrap(),
        std::fs::read_to_string(cut.join("best.toml")).unwrap()
    );
    // Made by another calibration: refused, naming the setting.
    let other = std::fs::read_to_string(&p)
        .unwrap()
        .replace("seed = 7", "seed = 8");
    std::fs::write(&p, other).unwrap();
    let o = granava()
        .args([
            "-q",
            "calibrate",
            p.to_str().unwrap(),
            "--out",
            cut.to_str().unwrap(),
            "--resume",
        ])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("`optimiser.seed` is 7 there, 8 now"),
        "{e}"
    );
}
