//! Model error in the Bayesian calibration: the nugget in the emulator's predictive variance,
//! the model-discrepancy term, the reachable outline target, the posterior predictive check,
//! and the prior that a flat likelihood must give back (the logit transform's Jacobian).

use crate::common;

use std::path::Path;

use common::{granava, read_csv, root};
use granava::calibrate::bayes::emulator::{Emulator, from_z, sample_posterior};
use granava::calibrate::bayes::gp::Gp;
use granava::calibrate::bayes::likelihood::{
    Term, TermKind, half_normal_quadrature, term_log_lik, terms,
};
use granava::calibrate::bayes::mcmc::McmcSettings;
use granava::calibrate::{Calibration, Evaluation, Parameter, Prior};
use granava::diagnostics;
use granava::sampling::{Dist, item_rng, open_unit};

fn param(name: &str, min: f64, max: f64, dist: Option<Dist>) -> Parameter {
    Parameter {
        name: name.into(),
        min,
        max,
        start: 0.5 * (min + max),
        prior: Prior::new(dist, min, max).unwrap(),
    }
}

/// Posterior draws (values) per chain, per parameter: [param][chain][draw].
fn posterior_values(params: &[Parameter], em: &Emulator, steps: usize) -> Vec<Vec<Vec<f64>>> {
    let s = McmcSettings {
        steps,
        burn_in: steps / 4,
        seed: 7,
        init_scale: 0.3,
    };
    let ch = sample_posterior(params, em, 4, &s, 1);
    (0..params.len())
        .map(|k| {
            ch.draws
                .iter()
                .map(|c| c.iter().map(|z| from_z(params, z).1[k]).collect())
                .collect()
        })
        .collect()
}

fn sorted(per_chain: &[Vec<f64>]) -> Vec<f64> {
    let mut v: Vec<f64> = per_chain.iter().flatten().copied().collect();
    v.sort_by(f64::total_cmp);
    v
}

fn sd(v: &[f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
}

/// With no likelihood term (log L ≡ 0) the MCMC, walking in logit coordinates, must give back
/// the truncated priors. A wrong log-Jacobian of x = min + (max − min)σ(z) shows as quantiles
/// pulled towards the middle or the bounds. The sample p-quantile has sd √(p(1−p)/ESS)/f(x_p)
/// (f the prior density); each is checked to 4.5 of those sd (10 quantiles in all, so a false
/// failure has probability < 1e-4).
#[test]
fn flat_likelihood_gives_back_the_prior() {
    let params = [
        param(
            "a",
            0.0,
            3.0,
            Some(Dist::TruncNormal {
                mean: 0.5,
                sd: 1.0,
                min: 0.0,
                max: 3.0,
            }),
        ),
        param(
            "b",
            0.05,
            2.0,
            Some(Dist::LogNormal {
                mu: -1.0,
                sigma: 0.6,
            }),
        ),
    ];
    let em = Emulator {
        terms: Vec::new(),
        gps: Vec::new(),
        inflate: true,
    };
    let vals = posterior_values(&params, &em, 20_000);
    for (p, per_chain) in params.iter().zip(&vals) {
        let ess = diagnostics::ess_bulk(per_chain).min(diagnostics::ess_tail(per_chain));
        assert!(ess > 1000.0, "{}: ESS {ess}", p.name);
        let s = sorted(per_chain);
        for q in [0.05, 0.25, 0.5, 0.75, 0.95] {
            let got = s[((s.len() - 1) as f64 * q) as usize];
            let want = p.prior.quantile(q);
            let f = p.prior.ln_pdf(want).exp();
            let tol = 4.5 * (q * (1.0 - q) / ess).sqrt() / f;
            assert!(
                (got - want).abs() < tol,
                "{} q{q}: posterior {got}, prior {want}, tolerance {tol}",
                p.name
            );
        }
    }
}

/// A GP fitted to noisy data: its predictive variance (of a simulation) at a training point is
/// at least the fitted nugget, and the latent variance is that minus the nugget.
#[test]
fn nugget_is_in_the_predictive_variance() {
    let mut rng = item_rng(3, 0, 0);
    let x: Vec<Vec<f64>> = (0..30).map(|i| vec![i as f64 / 29.0]).collect();
    // A smooth trend plus uniform noise of sd 0.3/√3 ≈ 0.17: the nugget must be found.
    let y: Vec<f64> = x
        .iter()
        .map(|u| (3.0 * u[0]).sin() + 0.3 * (2.0 * open_unit(&mut rng) - 1.0))
        .collect();
    let gp = Gp::fit(&x, &y).unwrap();
    let nug = gp.nugget();
    assert!(
        nug > 0.005,
        "nugget {nug}: the noise (variance 0.03) was not found"
    );
    for u in &x {
        let (_, v) = gp.predict(u);
        let (_, vl) = gp.predict_latent(u);
        assert!(v >= nug, "predictive variance {v} < nugget {nug}");
        assert!((v - vl - nug).abs() < 1e-12 * v.max(1.0));
    }
}

/// The half-normal quadrature integrates 1 and t² (E t² = 1 for t ~ half-normal(1)) exactly.
#[test]
fn half_normal_quadrature_moments() {
    let q = half_normal_quadrature();
    let m0: f64 = q.iter().map(|(_, w)| w).sum();
    let m2: f64 = q.iter().map(|(t, w)| w * t * t).sum();
    let m4: f64 = q.iter().map(|(t, w)| w * t.powi(4)).sum();
    assert!((m0 - 1.0).abs() < 1e-10 && (m2 - 1.0).abs() < 1e-10 && (m4 - 3.0).abs() < 1e-9);
}

/// An emulator of q(u) = 100 u on [0, 1] and an observation q = 150 it cannot reach. Without
/// discrepancy the posterior collapses onto u = 1 (sd ≈ σ/100 = 0.05 at most); with δ ~
/// half-normal(50) the misfit of ≥ 50 is explained by δ and the posterior must be clearly
/// wider (> 2×).
#[test]
fn discrepancy_widens_the_posterior_of_a_model_that_cannot_fit() {
    let x: Vec<Vec<f64>> = (0..12).map(|i| vec![i as f64 / 11.0]).collect();
    let y: Vec<f64> = x.iter().map(|u| 100.0 * u[0]).collect();
    let gp = Gp::fit(&x, &y).unwrap();
    let params = [param("u", 0.0, 1.0, None)];
    let term = |delta_scale| Term {
        name: "runout".into(),
        quantity: "q".into(),
        kind: TermKind::Runout { obs_m: 150.0 },
        sigma: 5.0,
        delta_scale,
    };
    let post_sd = |delta| {
        let em = Emulator {
            terms: vec![term(delta)],
            gps: vec![gp.clone()],
            inflate: true,
        };
        sd(&sorted(&posterior_values(&params, &em, 8000)[0]))
    };
    let (without, with) = (post_sd(None), post_sd(Some(50.0)));
    assert!(without < 0.05, "without discrepancy: sd {without}");
    assert!(with > 2.0 * without, "sd {with} with, {without} without");
    // And the term itself: at r = 0 both are near 0, at r = 50 the mixture is far less severe.
    let (l0, _, _) = term_log_lik(&term(None), 50.0, 0.0);
    let (l1, _, _) = term_log_lik(&term(Some(50.0)), 50.0, 0.0);
    assert!((l0 + 50.0).abs() < 1e-9 && l1 > -5.0, "{l0} {l1}");
}

/// "auto" gives a discrepancy to the terms the check puts outside and to no other, with τ the
/// distance of the observation from the simulated median (never below σ_k).
#[test]
fn auto_discrepancy_is_set_from_the_misfit_of_flagged_terms_only() {
    use granava::calibrate::bayes::discrepancy_from_misfit;
    use granava::calibrate::bayes::ppc::PpcTerm;
    let term = |name: &str, obs_m: f64, sigma: f64| Term {
        name: name.into(),
        quantity: "q".into(),
        kind: TermKind::Runout { obs_m },
        sigma,
        delta_scale: None,
    };
    let check = |name: &str, obs: f64, median: f64, sigma: f64, consistent| PpcTerm {
        term: name.into(),
        quantity: "q".into(),
        observed_lo: obs,
        observed_hi: obs,
        n: 8,
        sim_q05: median - 5.0,
        sim_median: median,
        sim_q95: median + 5.0,
        sigma,
        distance_sigma: ((obs - median).abs() - 5.0).max(0.0) / sigma,
        consistent: Some(consistent),
    };
    let mut terms = vec![
        term("a", 100.0, 4.0),
        term("b", 100.0, 4.0),
        term("c", 10.0, 4.0),
    ];
    let checks = [
        check("a", 100.0, 140.0, 4.0, false),
        check("b", 100.0, 102.0, 4.0, true),
        check("c", 10.0, 7.0, 4.0, false),
    ];
    let sw = discrepancy_from_misfit(&mut terms, &checks);
    assert_eq!(
        sw.iter().map(|s| s.term.as_str()).collect::<Vec<_>>(),
        ["a", "c"]
    );
    assert_eq!(terms[0].delta_scale, Some(40.0));
    assert_eq!(terms[1].delta_scale, None);
    // A misfit smaller than σ still gets τ = σ: never a discrepancy narrower than the noise.
    assert_eq!(terms[2].delta_scale, Some(4.0));
}

/// `likelihood.discrepancy`: "off", "auto" (the default), "fixed"; the booleans of earlier
/// files read as off and fixed; any other word refused with the choices named.
#[test]
fn the_discrepancy_key_takes_its_three_modes() {
    use granava::calibrate::file::{Discrepancy, LikelihoodCfg};
    let read = |v: &str| toml::from_str::<LikelihoodCfg>(&format!("discrepancy = {v}"));
    assert_eq!(read("\"off\"").unwrap().discrepancy, Discrepancy::Off);
    assert_eq!(read("\"auto\"").unwrap().discrepancy, Discrepancy::Auto);
    assert_eq!(read("\"fixed\"").unwrap().discrepancy, Discrepancy::Fixed);
    assert_eq!(read("false").unwrap().discrepancy, Discrepancy::Off);
    assert_eq!(read("true").unwrap().discrepancy, Discrepancy::Fixed);
    assert_eq!(
        toml::from_str::<LikelihoodCfg>("").unwrap().discrepancy,
        Discrepancy::Auto
    );
    let e = read("\"sometimes\"").unwrap_err().to_string();
    assert!(
        e.contains("\"off\", \"auto\"") && e.contains("\"fixed\""),
        "{e}"
    );
}

/// Runs `granava` with `args`, asserting success; its stdout and stderr.
fn run_ok(args: &[&str]) -> (String, String) {
    let o = granava().args(args).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// An exact twin (Voellmy μ = 0.3 on the inclined plane, no outline jitter): the area term's
/// residual at the truth must be ≈ 0 — the soft-CSI deficit against the observed outline equals
/// the truth's own (the outline, traced and rasterised back, gives the same mask up to the odd
/// edge cell: each moves the soft CSI by about 1/(outline cells) ≈ 0.003).
#[test]
fn area_residual_at_the_truth_of_an_exact_twin_is_zero() {
    let d = tempfile::tempdir().unwrap();
    let site = d.path().join("site");
    let scene = root().join("configs/inclined-plane.toml");
    run_ok(&[
        "-q",
        "observe",
        s(&scene),
        "--out",
        s(&site),
        "--set",
        "friction.mu=0.3",
    ]);
    let cfg = d.path().join("calib.toml");
    std::fs::write(
        &cfg,
        format!(
            "site = {:?}\n[[parameter]]\nname = \"friction.mu\"\nmin = 0.15\nmax = 0.45\n[bayes]\n",
            s(&site.join("site.toml"))
        ),
    )
    .unwrap();
    let cal = Calibration::load(&cfg).unwrap();
    let m = cal.evaluate(&[0.3]);
    let e = Evaluation::new(0, vec![0.3], &m, 0.0, "design");
    let ts = terms(&cal);
    let area = ts.iter().find(|t| t.name == "area").unwrap();
    let (r, _) = area.residual(area.quantity_of(&e).unwrap());
    assert!(r.abs() < 0.005, "area residual at the truth {r}");
}

/// The case in small: a twin released 3 m thick, calibrated with a thickness prior that
/// stops at 2 m. The volume term is outside the predictive check, "auto" gives it alone a
/// discrepancy, and the thickness, piled against its upper bound before that widening, is
/// named as the likely cause. ~30 simulations of ~0.05 s.
#[test]
fn a_twin_outside_the_prior_names_the_bound_behind_the_misfit() {
    let d = tempfile::tempdir().unwrap();
    let scene = root().join("configs/inclined-plane.toml");
    let site = d.path().join("site");
    run_ok(&[
        "-q",
        "observe",
        s(&scene),
        "--out",
        s(&site),
        "--set",
        "release.thickness_m=3.0",
        "--volume-error",
        "0.05",
        "--outline-jitter-m",
        "10",
        "--runout-error-m",
        "10",
    ]);
    let cfg = d.path().join("calib.toml");
    std::fs::write(
        &cfg,
        format!(
            "site = {:?}\n\
             [[parameter]]\nname = \"friction.mu\"\nmin = 0.15\nmax = 0.45\n\
             [[parameter]]\nname = \"release.thickness_m\"\nmin = 1.0\nmax = 2.0\n\
             [bayes]\ndesign = 16\nactive = 8\nbatch = 4\nchains = 4\nsteps = 4000\nrerun = 0\nppc = 8\nsobol_samples = 256\n\
             [likelihood]\narea_sigma = 0.03\noutline_sd_m = 5.0\nrunout_sigma_m = 10.0\n",
            s(&site.join("site.toml"))
        ),
    )
    .unwrap();
    let out = d.path().join("out");
    let (stdout, stderr) = run_ok(&["-q", "calibrate", s(&cfg), "--out", s(&out)]);
    assert!(
        stderr.contains("warning: MISFIT: the model cannot fit the volume observation"),
        "{stderr}"
    );
    assert!(
        stderr.contains(
            "warning: AGAINST ITS BOUND before the discrepancy: release.thickness_m's posterior"
        ) && stderr.contains("against its upper bound"),
        "{stderr}"
    );
    assert!(!stderr.contains("NOISE:"), "{stderr}");
    assert!(
        stdout.contains("discrepancy: on for volume (τ = "),
        "{stdout}"
    );
    let best = std::fs::read_to_string(out.join("best.toml")).unwrap();
    assert!(
        best.contains("\n# AGAINST ITS BOUND before the discrepancy: release.thickness_m"),
        "{best}"
    );
    // trace.csv, written again after the switch, holds every simulation once, in order.
    let (h, rows) = read_csv(&out.join("trace.csv"));
    let (ix, ll) = (
        h.iter().position(|c| c == "index").unwrap(),
        h.iter().position(|c| c == "log_likelihood").unwrap(),
    );
    assert_eq!(rows.len(), 16 + 8 + 8);
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r[ix], k.to_string());
        assert!(r[ll].parse::<f64>().is_ok(), "{r:?}");
    }

    // With the discrepancy off the posterior stays against the bound, and the plain bound
    // warning says so.
    let off = d.path().join("off.toml");
    std::fs::write(
        &off,
        std::fs::read_to_string(&cfg)
            .unwrap()
            .replace("[likelihood]\n", "[likelihood]\ndiscrepancy = \"off\"\n"),
    )
    .unwrap();
    let out_off = d.path().join("out-off");
    run_ok(&["-q", "calibrate", s(&off), "--out", s(&out_off)]);
    let best = std::fs::read_to_string(out_off.join("best.toml")).unwrap();
    assert!(
        best.contains("\n# AGAINST ITS BOUND: the posterior of `release.thickness_m` lies against its upper bound")
            && best.contains("# Discrepancy: off"),
        "{best}"
    );
}

/// A calibration whose σ is not its twin's noise says so, term by term: an exact runout point
/// against a stated 10 m, an outline jittered by up to 8 m (sd 4 m) against a stated sd of 0;
/// made with the stated noise, the same calibration is silent.
#[test]
fn a_sigma_that_is_not_the_twins_noise_is_named() {
    use granava::calibrate::bayes::likelihood::noise_warnings;
    let d = tempfile::tempdir().unwrap();
    let scene = root().join("configs/inclined-plane.toml");
    let calib = |site: &Path, outline_sd: f64| {
        let cfg = d.path().join("calib.toml");
        std::fs::write(
            &cfg,
            format!(
                "site = {:?}\n[[parameter]]\nname = \"friction.mu\"\nmin = 0.15\nmax = 0.45\n[bayes]\n\
                 [likelihood]\nrunout_sigma_m = 10.0\nvolume_sigma = 0.1\noutline_sd_m = {outline_sd:?}\n",
                s(&site.join("site.toml"))
            ),
        )
        .unwrap();
        let cal = Calibration::load(&cfg).unwrap();
        noise_warnings(&cal, &terms(&cal))
    };
    let exact = d.path().join("exact");
    run_ok(&[
        "-q",
        "observe",
        s(&scene),
        "--out",
        s(&exact),
        "--outline-jitter-m",
        "8",
        "--volume-error",
        "0.1",
    ]);
    let w = calib(&exact, 0.0);
    assert_eq!(w.len(), 2, "{w:#?}");
    // In the order of the terms: the area's outline, then the runout.
    assert!(
        w[0].contains("outline_sd_m` = 0 m but its twin was made with 4 m")
            && w[0].contains("narrower than the data warrant"),
        "{}",
        w[0]
    );
    assert!(
        w[1].starts_with("NOISE: the runout term states `likelihood.runout_sigma_m` = 10 m")
            && w[1].contains("0 (exact)")
            && w[1].contains("wider than the data warrant")
            && w[1].contains("--runout-error-m 10"),
        "{}",
        w[1]
    );
    let noisy = d.path().join("noisy");
    run_ok(&[
        "-q",
        "observe",
        s(&scene),
        "--out",
        s(&noisy),
        "--outline-jitter-m",
        "8",
        "--volume-error",
        "0.1",
        "--runout-error-m",
        "10",
    ]);
    assert!(calib(&noisy, 4.0).is_empty(), "{:#?}", calib(&noisy, 4.0));
}

/// Observations made with the granular law on the Gongen analog (20 m cells), calibrated with
/// Voellmy μ, ξ: the posterior predictive check must report that the outline is out of the
/// model's reach (in ppc.csv and in the report), while the runout and volume, which Voellmy
/// can match, are consistent. ~34 simulations of ~0.2 s.
#[test]
fn misspecified_twin_is_reported_by_the_predictive_check() {
    let d = tempfile::tempdir().unwrap();
    let gongen = std::fs::read_to_string(root().join("configs/gongen-dry.toml")).unwrap();
    let gran = gongen.replace("cell_m = 10.0", "cell_m = 20.0");
    let (i, j) = (
        gran.find("[friction]").unwrap(),
        gran.find("[snow]").unwrap(),
    );
    let voel = format!(
        "{}[friction]\nlaw = \"voellmy\"\nmu = 0.2\nxi = 1000.0\n\n{}",
        &gran[..i],
        &gran[j..]
    );
    let (gp, vp) = (d.path().join("gran.toml"), d.path().join("voel.toml"));
    std::fs::write(&gp, &gran).unwrap();
    std::fs::write(&vp, &voel).unwrap();
    let site = d.path().join("site");
    run_ok(&["-q", "observe", s(&gp), "--out", s(&site)]);
    // The site now claims the Voellmy scene: the calibration runs the wrong rheology.
    let sp = site.join("site.toml");
    let text = std::fs::read_to_string(&sp).unwrap();
    let text: String = text
        .lines()
        .map(|l| {
            if l.starts_with("scene = ") {
                format!("scene = {:?}", s(&vp))
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&sp, text).unwrap();
    let cfg = d.path().join("calib.toml");
    std::fs::write(
        &cfg,
        format!(
            "site = {:?}\n\
             [[parameter]]\nname = \"friction.mu\"\nmin = 0.1\nmax = 0.5\n\
             [[parameter]]\nname = \"friction.xi\"\nmin = 200.0\nmax = 4000.0\n\
             [bayes]\ndesign = 16\nactive = 8\nbatch = 4\nchains = 4\nsteps = 4000\nrerun = 2\nppc = 8\nsobol_samples = 256\n\
             [likelihood]\narea_sigma = 0.01\nrunout_sigma_m = 20.0\nvolume_sigma = 0.05\n",
            s(&sp)
        ),
    )
    .unwrap();
    let out = d.path().join("out");
    // Where the user looks: the console's last lines, best.toml's header and table, the
    // manifest.
    let (stdout, stderr) = run_ok(&["-q", "calibrate", s(&cfg), "--out", s(&out)]);
    assert!(
        stderr.contains("warning: MISFIT: the model cannot fit the area observation"),
        "{stderr}"
    );
    assert!(!stderr.contains("fit the runout observation"), "{stderr}");
    let last = stdout.lines().last().unwrap_or("");
    assert!(
        last.starts_with("predictive check: 1 of 3 observations outside, joint p = "),
        "{stdout}"
    );
    let best = std::fs::read_to_string(out.join("best.toml")).unwrap();
    assert!(
        best.starts_with("# Best = ") && best.contains("\n# MISFIT: the model cannot fit the area"),
        "{best}"
    );
    let bt: toml::Table = toml::from_str(&best).unwrap();
    let pc = bt["predictive_check"].as_table().unwrap();
    assert_eq!(pc["area"].as_str(), Some("outside"));
    assert_eq!(pc["runout"].as_str(), Some("consistent"));
    // "auto" (the default) gives the flagged term alone a discrepancy, τ from its misfit (at
    // least its σ = 0.01), says so, and draws the posterior again with it.
    let tau = pc["discrepancy_tau"].as_table().unwrap();
    assert!(tau["area"].as_float().unwrap() >= 0.01, "{tau:?}");
    assert_eq!(tau.len(), 1, "{tau:?}");
    assert!(
        stdout.contains("discrepancy: on for area (τ = "),
        "{stdout}"
    );
    assert!(best.contains("\n# Discrepancy: on for area"), "{best}");
    let joint = pc["joint_p"].as_float().unwrap();
    assert!((0.0..=1.0).contains(&joint), "{joint}");
    let man: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(man["checks"]["predictive_check"]["area"], "outside");
    // `granava hazard` refuses a map from this posterior before any member runs, and draws
    // it with --accept-misfit, its report warning at the top.
    let ens = d.path().join("ens.toml");
    std::fs::write(
        &ens,
        format!(
            "scene = {:?}\nmembers = 4\nseed = 1\n[posterior]\ncsv = {:?}\n\
             [[threshold]]\nfield = \"peak_pressure_kpa\"\nvalues = [1.0]\n",
            s(&vp),
            s(&out.join("posterior.csv"))
        ),
    )
    .unwrap();
    let map = d.path().join("map");
    let refused = granava()
        .args(["-q", "hazard", s(&ens), "--out", s(&map)])
        .output()
        .unwrap();
    let msg = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{msg}");
    assert!(
        msg.contains("cannot fit its observations") && msg.contains("--accept-misfit"),
        "{msg}"
    );
    assert!(
        !map.join("members.csv").exists(),
        "members ran before the refusal"
    );
    let accepted = granava()
        .args(["-q", "hazard", s(&ens), "--out", s(&map), "--accept-misfit"])
        .output()
        .unwrap();
    let msg = String::from_utf8_lossy(&accepted.stderr);
    assert!(accepted.status.success(), "{msg}");
    assert!(msg.contains("MISFIT accepted"), "{msg}");
    let report = std::fs::read_to_string(map.join("report.md")).unwrap();
    let top: String = report.lines().take(4).collect::<Vec<_>>().join("\n");
    assert!(
        top.contains("**WARNING (MISFIT)") && top.contains("the area observation"),
        "{top}"
    );
    let (h, rows) = read_csv(&out.join("ppc.csv"));
    let col = |n: &str| h.iter().position(|c| c == n).unwrap();
    let verdict = |t: &str| {
        rows.iter()
            .find(|r| r[0] == t)
            .map(|r| r[col("verdict")].clone())
            .unwrap()
    };
    assert_eq!(verdict("area"), "outside", "{rows:?}");
    assert_eq!(verdict("runout"), "consistent", "{rows:?}");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("WARNING: the model cannot reproduce area"),
        "{report}"
    );
    let (h, trace) = read_csv(&out.join("trace.csv"));
    let ph = h.iter().position(|c| c == "phase").unwrap();
    assert_eq!(trace.iter().filter(|r| r[ph] == "ppc").count(), 8);
    // posterior.csv holds scene values only: no discrepancy columns for the hazard runner.
    let (h, _) = read_csv(&out.join("posterior.csv"));
    assert_eq!(
        h,
        [
            "draw",
            "chain",
            "friction.mu",
            "friction.xi",
            "log_posterior"
        ]
    );
}
