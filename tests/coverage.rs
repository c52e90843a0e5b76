//! `granava coverage`: the quick study's coverage lies within its binomial band, its outputs
//! agree with each other, a re-run resumes finished replicates, bad files name the key.

use crate::common;

use std::path::{Path, PathBuf};

use common::{granava, read_csv, root};
use granava::coverage::{self, Status, Study};

fn quick() -> PathBuf {
    root().join("configs/coverage-quick.toml")
}

/// P(X ≤ k) for X ~ Binomial(n, p), summed directly (independent of the crate's band).
fn binom_cdf(k: usize, n: usize, p: f64) -> f64 {
    let mut c = 1.0f64; // C(n, i)
    let mut s = 0.0;
    for i in 0..=k.min(n) {
        if i > 0 {
            c *= (n - i + 1) as f64 / i as f64;
        }
        s += c * p.powi(i as i32) * (1.0 - p).powi((n - i) as i32);
    }
    s
}

/// Whether `k` of `n` is inside the two-sided acceptance region of Binomial(n, p) that cuts
/// off at most `tail` on each side.
fn within_band(k: usize, n: usize, p: f64, tail: f64) -> bool {
    let below = if k == 0 {
        1.0
    } else {
        1.0 - binom_cdf(k - 1, n, p)
    }; // P(X ≥ k)
    let above = binom_cdf(k, n, p); // P(X ≤ k)
    below > tail && above > tail
}

fn csv_rows(out: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    read_csv(&out.join("coverage.csv"))
}

/// The quick study, run once: coverage within band, consistent outputs, then resume.
#[test]
fn quick_study_is_calibrated_consistent_and_resumes() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("cov");
    let study = Study::load(&quick()).unwrap();
    let n = study.file.replicates;
    let res = coverage::run(&study, &out, None, &|_| {}).unwrap();
    assert_eq!((res.ran, res.resumed), (n, 0));
    let ok: Vec<_> = res
        .records
        .iter()
        .filter(|r| r.status == Status::Ok)
        .collect();
    // A failed replicate is allowed but must be rare on this path: every θ in the prior box
    // affects cells and stays on the DEM.
    assert!(
        ok.len() >= n - 1,
        "{} of {n} replicates failed",
        n - ok.len()
    );

    let (h, rows) = csv_rows(&out);
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    let (cp, cs, cr, cn, cpit, c50, c90) = (
        col("parameter"),
        col("status"),
        col("rank"),
        col("n_draws"),
        col("pit"),
        col("covered_50"),
        col("covered_90"),
    );
    assert_eq!(rows.len(), n * study.cal.params.len());
    let md = std::fs::read_to_string(out.join("coverage.md")).unwrap();
    for p in &study.cal.params {
        let mine: Vec<&Vec<String>> = rows
            .iter()
            .filter(|r| r[cp] == p.name && r[cs] == "ok")
            .collect();
        let m = mine.len();
        let (mut k50, mut k90) = (0, 0);
        for r in &mine {
            let rank: usize = r[cr].parse().unwrap();
            let l: usize = r[cn].parse().unwrap();
            assert!(l >= 2 && rank <= l, "rank {rank} of {l}");
            let pit: f64 = r[cpit].parse().unwrap();
            assert!((0.0..=1.0).contains(&pit));
            // The coverage flags are the central intervals of the posterior CDF value.
            assert_eq!(r[c50] == "true", (pit - 0.5).abs() <= 0.25);
            assert_eq!(r[c90] == "true", (pit - 0.5).abs() <= 0.45);
            k50 += (r[c50] == "true") as usize;
            k90 += (r[c90] == "true") as usize;
        }
        // The report's table states the same counts.
        for (a, k) in [(50, k50), (90, k90)] {
            let cell = format!("| `{}` | {a} % | {k}/{m} |", p.name);
            assert!(md.contains(&cell), "{cell} not in coverage.md:\n{md}");
        }
        // The finding this test exists for: a calibrated posterior covers the truth in about
        // a fraction `level` of the replicates; outside the band of Binomial(m, level) the
        // posterior is over- or underconfident. Four checks (two parameters, two levels):
        // each band cuts 0.025/4 per side, so the test as a whole fails by chance ≤ 5 %.
        let tail = 0.025 / 4.0;
        assert!(
            within_band(k50, m, 0.5, tail),
            "{}: 50 % intervals cover {k50}/{m}\n{md}",
            p.name
        );
        assert!(
            within_band(k90, m, 0.9, tail),
            "{}: 90 % intervals cover {k90}/{m}\n{md}",
            p.name
        );
    }
    // Sharpness: each replicate's posterior 90 % width over the prior's, in (0, 1] up to the
    // sampling noise of a quantile, and the report's median of it.
    let cw = col("width_ratio");
    for p in &study.cal.params {
        let mut w: Vec<f64> = rows
            .iter()
            .filter(|r| r[cp] == p.name && r[cs] == "ok")
            .map(|r| r[cw].parse().unwrap())
            .collect();
        assert!(w.iter().all(|v| *v > 0.0 && *v < 1.2), "{w:?}");
        w.sort_by(f64::total_cmp);
        let med = w[((w.len() - 1) as f64 * 0.5).round() as usize];
        let cell = format!("| `{}` | {med:.2} |", p.name);
        assert!(md.contains(&cell), "{cell} not in coverage.md:\n{md}");
    }
    assert!(md.contains("share a family-wise error of 5 %"), "{md}");
    // The twins' scalar noise is the calibration's stated σ: the runout point ±10 m and
    // ln(volume) ±0.1, recorded in each twin's truth.toml.
    let truth: toml::Table = toml::from_str(
        &std::fs::read_to_string(out.join("replicates/0000/site/truth.toml")).unwrap(),
    )
    .unwrap();
    assert_eq!(truth["noise"]["runout_sigma_m"].as_float(), Some(10.0));
    assert_eq!(truth["noise"]["volume_sigma"].as_float(), Some(0.1));
    let png = std::fs::read(out.join("coverage.png")).unwrap();
    assert!(png.starts_with(b"\x89PNG") && png.len() > 10_000);
    let resolved = std::fs::read_to_string(out.join("coverage.resolved.toml")).unwrap();
    assert!(resolved.contains("seed = 1") && resolved.contains("granava "));

    resume(&study, &out, n);
}

/// A re-run redoes nothing; one replicate whose marker is gone is redone, alone, identically.
fn resume(study: &Study, out: &Path, n: usize) {
    let before = std::fs::read_to_string(out.join("coverage.csv")).unwrap();
    let res = coverage::run(study, out, None, &|_| panic!("nothing should run")).unwrap();
    assert_eq!((res.ran, res.resumed), (0, n));
    assert_eq!(
        std::fs::read_to_string(out.join("coverage.csv")).unwrap(),
        before
    );
    let r = 3;
    std::fs::remove_file(out.join(format!("replicates/{r:04}/complete"))).unwrap();
    let redone = std::sync::Mutex::new(Vec::new());
    let res = coverage::run(study, out, None, &|rec| {
        redone.lock().unwrap().push(rec.replicate)
    })
    .unwrap();
    assert_eq!((res.ran, res.resumed), (1, n - 1));
    assert_eq!(*redone.lock().unwrap(), vec![r]);
    // Replicate r depends only on (seed, r): redone, it gives the same rows.
    assert_eq!(
        std::fs::read_to_string(out.join("coverage.csv")).unwrap(),
        before
    );
}

/// The message of loading a coverage file `body` written beside the quick calibration.
fn load_err(body: &str) -> String {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("cov.toml");
    let cal = root().join("configs/calibrate-coverage-quick.toml");
    std::fs::write(
        &p,
        format!("calibration = {:?}\n{body}", cal.to_string_lossy()),
    )
    .unwrap();
    match Study::load(&p) {
        Ok(_) => panic!("expected an error for:\n{body}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_coverage_files_name_the_key() {
    let e = load_err("replicats = 20\n");
    assert!(e.contains("replicats"), "{e}");
    let e = load_err("bins = 7\n");
    assert!(e.contains("`bins`") && e.contains("100"), "{e}");
    let e = load_err("[twin]\noutline_jitter_m = 2.0\n");
    assert!(
        e.contains("twin.outline_jitter_m") && e.contains("one cell"),
        "{e}"
    );
    let e = load_err("[twin]\noutline_jitter_m = 20.0\noutline_jitter_cells = 2.0\n");
    assert!(e.contains("not both"), "{e}");
    let e = load_err("[twin]\nvolume_error = -0.1\n");
    assert!(e.contains("twin.volume_error"), "{e}");
    let e = load_err("noise = \"sometimes\"\n");
    assert!(e.contains("sometimes") && e.contains("likelihood"), "{e}");
    let e = load_err("[twin]\nrunout_error_m = -1.0\n");
    assert!(e.contains("twin.runout_error_m"), "{e}");
    let e = load_err("[twin]\npoints = [[125.0, 5.0]]\n");
    assert!(e.contains("twin.speed_error_m_s"), "{e}");
    let e = load_err("[twin]\nfront_times_s = [-5.0]\n");
    assert!(e.contains("twin.front_times_s"), "{e}");
    let e = load_err("[twin]\noverrides = { \"friction.mu\" = 0.3 }\n");
    assert!(e.contains("friction.mu") && e.contains("calibrated"), "{e}");
    let e = load_err("[twin]\noverrides = { \"friction.nope\" = 1.0 }\n");
    assert!(e.contains("twin.overrides") && e.contains("nope"), "{e}");
    // A calibration without [bayes] has no posterior to check.
    let d = tempfile::tempdir().unwrap();
    let cal = d.path().join("opt.toml");
    let site = root().join("observations/coverage-plane-twin/site.toml");
    std::fs::write(
        &cal,
        format!(
            "site = {:?}\n[[parameter]]\nname = \"friction.mu\"\nmin = 0.2\nmax = 0.4\n",
            site.to_string_lossy()
        ),
    )
    .unwrap();
    let p = d.path().join("cov.toml");
    std::fs::write(&p, "calibration = \"opt.toml\"\n").unwrap();
    let e = Study::load(&p).err().unwrap().to_string();
    assert!(e.contains("[bayes]") && e.contains("calibration"), "{e}");
}

/// `noise = "robustness"`: the twins get `[twin]`'s noise (here an exact runout point and a
/// 5 % volume error), not the calibration's σ, and coverage.md says which mode ran.
#[test]
fn robustness_mode_uses_the_twin_noise() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("cov.toml");
    let cal = root().join("configs/calibrate-coverage-quick.toml");
    std::fs::write(
        &p,
        format!(
            "calibration = {:?}\nnoise = \"robustness\"\n[twin]\nvolume_error = 0.05\nrunout_error_m = 0.0\npoints = [[125.0, 5.0]]\nspeed_error_m_s = 1.0\n",
            cal.to_string_lossy()
        ),
    )
    .unwrap();
    let study = Study::load(&p).unwrap();
    let out = d.path().join("out");
    coverage::run(&study, &out, Some(2), &|_| {}).unwrap();
    let truth: toml::Table = toml::from_str(
        &std::fs::read_to_string(out.join("replicates/0001/site/truth.toml")).unwrap(),
    )
    .unwrap();
    assert_eq!(truth["noise"]["runout_sigma_m"].as_float(), Some(0.0));
    assert_eq!(truth["noise"]["volume_sigma"].as_float(), Some(0.05));
    let md = std::fs::read_to_string(out.join("coverage.md")).unwrap();
    assert!(md.contains("- noise: `robustness`"), "{md}");
}

#[test]
fn cli_reports_a_bad_file() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("cov.toml");
    std::fs::write(&p, "calibration = \"missing.toml\"\n").unwrap();
    let o = granava()
        .args(["coverage", p.to_str().unwrap(), "--out"])
        .arg(d.path().join("out"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("missing.toml"), "{err}");
}
