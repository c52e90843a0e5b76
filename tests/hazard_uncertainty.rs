//! Honest error bars of `granava hazard` (issue #11), end to end on the inclined plane: the
//! per-cell Wilson interval rasters, the effective-members warning for an autocorrelated
//! posterior, the warning for an input that the posterior's calibration held fixed, and the
//! failure-dependence verdict.

use crate::common;

use common::{granava, root};
use granava::sampling::{item_rng, normal_quantile};
use rand::Rng;
use std::path::{Path, PathBuf};
use std::process::Output;

fn run(args: &[&str]) -> Output {
    granava().arg("--quiet").args(args).output().unwrap()
}

/// Runs `granava hazard ens --out out`, which must succeed; returns (stdout, stderr).
fn hazard(ens: &Path, out: &Path) -> (String, String) {
    let o = run(&[
        "hazard",
        ens.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let (so, se) = (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    );
    assert!(o.status.success(), "granava hazard failed:\n{so}\n{se}");
    (so, se)
}

fn scene() -> PathBuf {
    root().join("configs/inclined-plane.toml")
}

/// A posterior.csv of `chains` AR(1) chains of `n` draws of friction.mu around 0.27
/// (coefficient `rho`: ESS ≈ chains·n·(1 − ρ)/(1 + ρ)).
fn write_posterior(dir: &Path, chains: usize, n: usize, rho: f64) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let mut s = String::from("draw,chain,friction.mu,log_posterior\n");
    let mut d = 0;
    for c in 0..chains {
        let mut rng = item_rng(3, c as u64, 0);
        let mut x: f64 = 0.0;
        for _ in 0..n {
            let e = normal_quantile(rng.random_range(1e-12..1.0 - 1e-12));
            x = rho * x + (1.0 - rho * rho).sqrt() * e;
            let mu = (0.27 + 0.02 * x).clamp(0.2, 0.35);
            s += &format!("{d},{c},{mu},-1.0\n");
            d += 1;
        }
    }
    let p = dir.join("posterior.csv");
    std::fs::write(&p, s).unwrap();
    p
}

/// An ensemble of 12 members of the inclined plane with the posterior `csv`, `inputs` (TOML
/// `[[input]]` tables) and the 1 kPa and "reached" maps.
fn write_ensemble(dir: &Path, csv: &Path, inputs: &str) -> PathBuf {
    let p = dir.join("ens.toml");
    std::fs::write(
        &p,
        format!(
            "scene = {:?}\nmembers = 12\nseed = 7\n[posterior]\ncsv = {:?}\n{inputs}\n[[threshold]]\nfield = \"peak_pressure_kpa\"\nvalues = [1.0]\n[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [0.01]\n",
            scene().to_str().unwrap(),
            csv.to_str().unwrap()
        ),
    )
    .unwrap();
    p
}

fn read(p: &Path) -> granava::terrain::Raster<f64> {
    granava::io::read_raster(p).unwrap()
}

#[test]
fn the_resolved_calibration_name_is_the_one_calibrate_writes() {
    assert_eq!(
        granava::hazard::posterior::CALIBRATION_RESOLVED,
        granava::calibrate::RESOLVED_FILE
    );
    // The predictive check hazard reads (`--accept-misfit`) is the one calibrate writes.
    assert_eq!(
        granava::hazard::posterior::PPC_FILE,
        granava::calibrate::bayes::ppc::PPC_FILE
    );
}

#[test]
fn wilson_rasters_bracket_the_probabilities_with_nonzero_width_at_0_and_1() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("out");
    hazard(&root().join("configs/hazard-test.toml"), &out);
    assert!(!out.join("se_prob_peak_pressure_kpa_gt_1.tif").exists());
    // Without a posterior the intervals are over the n = 12 members; the closed form at 95 %
    // (z = 1.959964, from python3's statistics.NormalDist) is recomputed here.
    let (n, z) = (12.0_f64, 1.959_964_f64);
    let (mut seen0, mut seen1) = (false, false);
    for stem in [
        "prob_peak_pressure_kpa_gt_1",
        "prob_peak_pressure_kpa_gt_30",
        "prob_peak_depth_m_gt_0.01",
    ] {
        let p = read(&out.join(format!("{stem}.tif")));
        let lo = read(&out.join(format!("ci_low_{stem}.tif")));
        let hi = read(&out.join(format!("ci_high_{stem}.tif")));
        assert!(p.geom.same_grid(&lo.geom) && p.geom.same_grid(&hi.geom));
        for c in 0..p.data.len() {
            let (pv, l, h) = (p.data[c], lo.data[c], hi.data[c]);
            if !pv.is_finite() {
                assert!(!l.is_finite() && !h.is_finite());
                continue;
            }
            assert!(l <= pv && pv <= h && l < h, "cell {c}: {l} {pv} {h}");
            let d = 1.0 + z * z / n;
            let centre = (pv + z * z / (2.0 * n)) / d;
            let half = z / d * (pv * (1.0 - pv) / n + z * z / (4.0 * n * n)).sqrt();
            // 1e-6: the GeoTIFFs are f32 (6e-8 on values ≤ 1) and z has six decimals.
            assert!(
                (l - (centre - half).max(0.0)).abs() < 1e-6,
                "{stem} cell {c}"
            );
            assert!(
                (h - (centre + half).min(1.0)).abs() < 1e-6,
                "{stem} cell {c}"
            );
            if pv == 0.0 {
                seen0 = true;
                assert!((h - z * z / (n + z * z)).abs() < 1e-6);
            }
            if pv == 1.0 {
                seen1 = true;
                assert!(l < 1.0 - 0.2);
            }
        }
    }
    assert!(seen0 && seen1, "expected cells with p = 0 and p = 1");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("Wilson score interval"), "{report}");
    assert!(report.contains("widest interval"), "{report}");
    assert!(
        report.contains("ci_low_prob_peak_pressure_kpa_gt_1.tif"),
        "{report}"
    );
    assert!(!report.contains("Posterior draws"));
}

#[test]
fn more_members_than_the_posterior_ess_is_warned_about_and_fewer_is_not() {
    let t = tempfile::tempdir().unwrap();
    // ρ = 0.995 over 2 × 200 draws: ESS ≈ 400 · 0.005/1.995 ≈ 1, far below 12 members.
    let sticky = write_posterior(&t.path().join("sticky"), 2, 200, 0.995);
    let ens = write_ensemble(&t.path().join("sticky"), &sticky, "");
    let out = t.path().join("out-sticky");
    let (_, err) = hazard(&ens, &out);
    assert!(
        err.contains("warning: 12 members but the posterior's draws are worth about"),
        "{err}"
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("## Posterior draws"), "{report}");
    assert!(report.contains("distinct rows of the 400 in the posterior (2 chains)"));
    assert!(report.contains("members but the posterior's draws are worth"));
    assert!(report.contains("Conditioning: not checked"), "{report}");
    // The intervals use the effective members, fewer than 12: wider than over 12 at p̂ = 0.
    let hi = read(&out.join("ci_high_prob_peak_depth_m_gt_0.01.tif"));
    let p = read(&out.join("prob_peak_depth_m_gt_0.01.tif"));
    let z2 = 1.959_964_f64.powi(2);
    let c = p.data.iter().position(|v| *v == 0.0).unwrap();
    assert!(hi.data[c] > z2 / (12.0 + z2) + 0.05, "{}", hi.data[c]);
    // Independent draws, 4 × 100: ESS ≈ 400 > 12: no warning.
    let iid = write_posterior(&t.path().join("iid"), 4, 100, 0.0);
    let ens = write_ensemble(&t.path().join("iid"), &iid, "");
    let (_, err) = hazard(&ens, &t.path().join("out-iid"));
    assert!(!err.contains("the posterior's draws are worth"), "{err}");
}

#[test]
fn an_input_the_calibration_held_fixed_is_warned_about() {
    let t = tempfile::tempdir().unwrap();
    let post = t.path().join("calib");
    let csv = write_posterior(&post, 4, 100, 0.0);
    // The calibration beside the posterior, as `granava calibrate` leaves it: its site's scene
    // is the inclined plane (release.thickness_m = 2.0), μ its only free parameter.
    let site = t.path().join("site.toml");
    std::fs::write(
        &site,
        format!(
            "name = \"plane\"\nscene = {:?}\n",
            scene().to_str().unwrap()
        ),
    )
    .unwrap();
    let write_calib = |params: &str| {
        std::fs::write(
            post.join("calibration.resolved.toml"),
            format!("site = {:?}\n{params}", site.to_str().unwrap()),
        )
        .unwrap()
    };
    write_calib("[[parameter]]\nname = \"friction.mu\"\nmin = 0.2\nmax = 0.35\n");
    let input = "[[input]]\nname = \"release.thickness_m\"\ndist = { dist = \"uniform\", min = 1.5, max = 2.5 }\n";
    let ens = write_ensemble(t.path(), &csv, input);
    let out = t.path().join("out");
    let (_, err) = hazard(&ens, &out);
    assert!(
        err.contains("warning: [[input]] `release.thickness_m` varies a value")
            && err.contains("conditioned on release.thickness_m = 2.0")
            && err.contains("free it in the calibration")
            && err.contains("fix it in the ensemble"),
        "{err}"
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("conditioned on release.thickness_m = 2.0"),
        "{report}"
    );
    // Freed in the calibration: no warning.
    write_calib(
        "[[parameter]]\nname = \"friction.mu\"\nmin = 0.2\nmax = 0.35\n[[parameter]]\nname = \"release.thickness_m\"\nmin = 1.0\nmax = 3.0\n",
    );
    let (_, err) = hazard(&ens, &t.path().join("out2"));
    assert!(!err.contains("warning: [[input]]"), "{err}");
    let report = std::fs::read_to_string(t.path().join("out2/report.md")).unwrap();
    assert!(
        report.contains("nothing the posterior held fixed is varied"),
        "{report}"
    );
}

#[test]
fn failures_that_depend_on_an_input_are_named() {
    let t = tempfile::tempdir().unwrap();
    // μ < 0 is rejected by the scene: the failures are exactly the lowest μ (about a third).
    let p = t.path().join("ens.toml");
    std::fs::write(
        &p,
        format!(
            "scene = {:?}\nmembers = 12\nseed = 3\n[[input]]\nname = \"friction.mu\"\ndist = {{ dist = \"uniform\", min = -0.2, max = 0.4 }}\n[[input]]\nname = \"release.thickness_m\"\ndist = {{ dist = \"uniform\", min = 1.5, max = 2.5 }}\n[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [0.01]\n",
            scene().to_str().unwrap()
        ),
    )
    .unwrap();
    let out = t.path().join("out");
    hazard(&p, &out);
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("**Failures depend on `friction.mu`")
            && report.contains("the map is biased where `friction.mu` is low"),
        "{report}"
    );
    // The thickness is drawn independently of μ (Latin hypercube columns): not named.
    assert!(
        !report.contains("Failures depend on `release.thickness_m`"),
        "{report}"
    );
}
