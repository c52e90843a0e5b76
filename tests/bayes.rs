//! The Bayesian calibration: the emulator, the sampler and its diagnostics, the Sobol
//! indices against closed forms, bad `[bayes]` / `[likelihood]` / `prior` input, and one cheap
//! end-to-end `granava calibrate` on a synthetic twin of the inclined plane.

use crate::common;
use common::{granava, load_calib_err as load_err, read_csv, root};

use granava::calibrate::Prior;
use granava::calibrate::bayes::POSTERIOR_FILE;
use granava::calibrate::bayes::gp::{Gp, Hyper};
use granava::calibrate::bayes::mcmc::{self, McmcSettings};
use granava::calibrate::bayes::sensitivity::sobol_indices;
use granava::diagnostics;
use granava::sampling::{Design, Dist, design_point, item_rng, normal_quantile, open_unit};

fn lhs(n: usize, d: usize, seed: u64) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| design_point(Design::LatinHypercube, seed, n, i, d))
        .collect()
}

fn smooth(u: &[f64]) -> f64 {
    (2.0 * u[0]).sin() + 0.5 * (3.0 * u[1]).cos() + u[0] * u[1]
}

/// 40 Latin-hypercube points in 2-D (spacing h ≈ 1/√40 ≈ 0.16) of a function whose
/// derivatives are O(1) to O(10): a Matérn-5/2 interpolant's error scales like h^{5/2}·|f'''|,
/// i.e. ≈ 0.01·10 = 0.1 at worst, far less in the bulk. The test asks for a worst error below
/// 0.1 on a 21×21 grid, an RMS below 0.02, a leave-one-out RMSE below 5 % of the data's sd,
/// and standardised LOO residuals that are calibrated (RMS within [0.3, 2]).
#[test]
fn gp_recovers_a_smooth_function() {
    let x = lhs(40, 2, 3);
    let y: Vec<f64> = x.iter().map(|u| smooth(u)).collect();
    let gp = Gp::fit(&x, &y).unwrap();
    let (mut worst, mut se, mut n) = (0.0f64, 0.0, 0.0);
    for i in 0..=20 {
        for j in 0..=20 {
            let u = [i as f64 / 20.0, j as f64 / 20.0];
            let (m, v) = gp.predict(&u);
            let e = (m - smooth(&u)).abs();
            assert!(v >= 0.0);
            worst = worst.max(e);
            se += e * e;
            n += 1.0;
        }
    }
    let rms = (se / n).sqrt();
    assert!(worst < 0.1, "worst error {worst}");
    assert!(rms < 0.02, "rms error {rms}");
    let s = gp.loo_summary();
    assert!(s.relative < 0.05, "{s:?}");
    assert!(
        s.standardized_rms > 0.3 && s.standardized_rms < 2.0,
        "{s:?}"
    );
    // Interpolation: at a training point the mean is the data (nugget small).
    let (m, _) = gp.predict(&x[5]);
    assert!((m - y[5]).abs() < 1e-3, "{m} vs {}", y[5]);
}

#[test]
fn loo_closed_form_equals_refitting() {
    let x = lhs(15, 2, 11);
    let y: Vec<f64> = x.iter().map(|u| smooth(u) + 0.01 * u[0]).collect();
    let h = Hyper {
        ln_len: vec![0.4f64.ln(), 0.7f64.ln()],
        ln_sf2: 0.3,
        ln_nugget: 1e-3f64.ln(),
    };
    let (mean, scale) = (0.2, 0.9);
    let gp = Gp::with_hyper(&x, &y, mean, scale, &h).unwrap();
    let loo = gp.loo();
    for i in 0..x.len() {
        let (xi, yi): (Vec<Vec<f64>>, Vec<f64>) = x
            .iter()
            .zip(&y)
            .enumerate()
            .filter(|(k, _)| *k != i)
            .map(|(_, (a, b))| (a.clone(), *b))
            .unzip();
        let g = Gp::with_hyper(&xi, &yi, mean, scale, &h).unwrap();
        // The LOO variance is that of a noisy observation, latent variance + nugget: what
        // `predict` gives (the likelihood's variance of a simulation).
        let (m, v) = g.predict(&x[i]);
        assert!((m - loo[i].0).abs() < 1e-8, "{i}: {m} vs {}", loo[i].0);
        assert!((v - loo[i].1).abs() < 1e-8, "{i}: {v} vs {}", loo[i].1);
    }
}

/// A correlated 2-D Gaussian: mean (1, −2), sd (0.5, 2), correlation 0.8.
fn gauss(x: &[f64]) -> f64 {
    let (a, b) = ((x[0] - 1.0) / 0.5, (x[1] + 2.0) / 2.0);
    let r: f64 = 0.8;
    -0.5 * (a * a - 2.0 * r * a * b + b * b) / (1.0 - r * r)
}

#[test]
fn mcmc_recovers_a_gaussian_and_is_deterministic() {
    let starts = vec![
        vec![-3.0, 4.0],
        vec![4.0, -8.0],
        vec![0.0, 0.0],
        vec![2.0, 3.0],
    ];
    let s = McmcSettings {
        steps: 12000,
        burn_in: 4000,
        seed: 5,
        init_scale: 1.0,
    };
    let ch = mcmc::adaptive_metropolis(&gauss, &starts, &s);
    for (k, (mu, sd)) in [(1.0, 0.5), (-2.0, 2.0)].into_iter().enumerate() {
        let c = ch.coordinate(k);
        let all: Vec<f64> = c.iter().flatten().copied().collect();
        let m = all.iter().sum::<f64>() / all.len() as f64;
        let v = all.iter().map(|x| (x - m).powi(2)).sum::<f64>() / all.len() as f64;
        let ess = diagnostics::ess(&c);
        // Monte Carlo error of the mean: sd/√ESS; allow 4 of them.
        assert!(ess > 400.0, "ESS {ess}");
        assert!((m - mu).abs() < 4.0 * sd / ess.sqrt(), "mean {m} vs {mu}");
        assert!((v.sqrt() / sd - 1.0).abs() < 0.1, "sd {} vs {sd}", v.sqrt());
        let rhat = diagnostics::rank_rhat(&c);
        assert!(rhat < 1.01, "R-hat {rhat}");
    }
    for a in &ch.acceptance {
        assert!((0.1..0.6).contains(a), "acceptance {a}");
    }
    let again = mcmc::adaptive_metropolis(&gauss, &starts, &s);
    assert_eq!(ch.draws, again.draws);
}

#[test]
fn rhat_flags_chains_stuck_in_different_modes() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let n = Normal::new(0.0, 1.0).unwrap();
    let chains: Vec<Vec<f64>> = (0..4)
        .map(|c| {
            let off = if c < 2 { 0.0 } else { 5.0 };
            (0..1000).map(|_| off + n.sample(&mut rng)).collect()
        })
        .collect();
    assert!(diagnostics::rank_rhat(&chains) > 1.1);
    assert!(diagnostics::split_rhat(&chains) > 1.1);
    // And the same draws well mixed pass.
    let mixed: Vec<Vec<f64>> = (0..4)
        .map(|_| (0..1000).map(|_| n.sample(&mut rng)).collect())
        .collect();
    assert!(diagnostics::rank_rhat(&mixed) < 1.01);
    // Independent draws: ESS close to the number of draws.
    let e = diagnostics::ess(&mixed);
    assert!(e > 3000.0 && e < 5500.0, "ESS {e}");
}

/// Ishigami (a = 7, b = 0.1) on [−π, π]³: S1 = (0.3139, 0.4424, 0), ST = (0.5576, 0.4424,
/// 0.2437). With N = 4096 scrambled-Sobol base points the estimators' errors are ≲ 0.01;
/// tolerance 0.03.
#[test]
fn sobol_indices_of_ishigami() {
    let pi = std::f64::consts::PI;
    let f = |u: &[f64]| -> Vec<f64> {
        let x: Vec<f64> = u.iter().map(|v| -pi + 2.0 * pi * v).collect();
        vec![x[0].sin() + 7.0 * x[1].sin().powi(2) + 0.1 * x[2].powi(4) * x[0].sin()]
    };
    let s = sobol_indices(&f, 3, 1, 4096, 1).remove(0);
    let s1 = [0.3139, 0.4424, 0.0];
    let st = [0.5576, 0.4424, 0.2437];
    for k in 0..3 {
        assert!(
            (s.first[k] - s1[k]).abs() < 0.03,
            "S1[{k}] = {}",
            s.first[k]
        );
        assert!(
            (s.total[k] - st[k]).abs() < 0.03,
            "ST[{k}] = {}",
            s.total[k]
        );
    }
    // The variance: a²/8 + b π⁴/5 + b² π⁸/18 + 1/2.
    let v = 49.0 / 8.0 + 0.1 * pi.powi(4) / 5.0 + 0.01 * pi.powi(8) / 18.0 + 0.5;
    assert!((s.variance / v - 1.0).abs() < 0.03, "{} vs {v}", s.variance);
}

/// The bootstrap intervals of the Ishigami indices (true values as above) cover the truth and
/// narrow as 1/√N. Over 10 seeds × 6 indices at N = 1024 at least 54 of the 60 intervals must
/// cover: nominal 95 % gives 57 ± 1.7, and the bootstrap, treating the scrambled-Sobol rows as
/// independent, is if anything too wide. Width ratio N = 1024 → 4096: 2 for 1/√N; each
/// width's percentile ends from 200 replicates scatter by ~10 %, so the mean over 60 widths
/// lies within [1.7, 2.4].
#[test]
fn sobol_intervals_cover_ishigami_and_shrink() {
    let pi = std::f64::consts::PI;
    let f = |u: &[f64]| -> Vec<f64> {
        let x: Vec<f64> = u.iter().map(|v| -pi + 2.0 * pi * v).collect();
        vec![x[0].sin() + 7.0 * x[1].sin().powi(2) + 0.1 * x[2].powi(4) * x[0].sin()]
    };
    let s1 = [0.3139, 0.4424, 0.0];
    let st = [0.5576, 0.4424, 0.2437];
    let (mut covered, mut all) = (0, 0);
    let mut width = [0.0; 2];
    for seed in 1..=10 {
        for (w, n) in [1024, 4096].into_iter().enumerate() {
            let s = sobol_indices(&f, 3, 1, n, seed).remove(0);
            for k in 0..3 {
                for (ci, truth, est) in [
                    (s.first_ci[k], s1[k], s.first[k]),
                    (s.total_ci[k], st[k], s.total[k]),
                ] {
                    assert!(ci.0 <= est && est <= ci.1, "{ci:?} around {est}");
                    width[w] += ci.1 - ci.0;
                    if w == 0 {
                        all += 1;
                        covered += (ci.0 <= truth && truth <= ci.1) as usize;
                    }
                }
            }
        }
    }
    assert!(covered >= 54, "{covered} of {all} intervals cover");
    let ratio = width[0] / width[1];
    assert!((1.7..=2.4).contains(&ratio), "width ratio {ratio}");
}

#[test]
fn truncated_prior() {
    let p = Prior::new(Some(Dist::Normal { mean: 0.0, sd: 1.0 }), 0.0, 3.0).unwrap();
    // Half-normal: density 2φ(x) on [0, 3] (up to the mass above 3).
    let mass: f64 = 0.5 - 0.00135;
    let want = -0.5 * (2.0 * std::f64::consts::PI).ln() - mass.ln();
    assert!((p.ln_pdf(0.0) - want).abs() < 1e-3);
    assert_eq!(p.ln_pdf(-0.1), f64::NEG_INFINITY);
    assert!(p.quantile(0.0) >= 0.0 && p.quantile(1.0) <= 3.0);
    let (m, _) = p.mean_sd();
    assert!((m - 0.7979).abs() < 0.01, "{m}");
    let u = Prior::new(None, 2.0, 4.0).unwrap();
    assert!((u.mean_sd().1 - 2.0 / 12f64.sqrt()).abs() < 1e-3);
}

// ------------------------------------------------------------------------------------------
// Bad input
// ------------------------------------------------------------------------------------------

const DELTA: &str = "[[parameter]]\nname = \"friction.delta_deg\"\nmin = 1.0\nmax = 6.0\n";

#[test]
fn bad_prior_is_named() {
    for (prior, want) in [
        (
            "{ dist = \"normal\", mean = 3.0, sd = 0.0 }",
            "`sd` must be > 0",
        ),
        (
            "{ dist = \"normal\", mean = 3.0, sd = -1.0 }",
            "`sd` must be > 0",
        ),
        (
            "{ dist = \"uniform\", min = 4.0, max = 2.0 }",
            "`min` must be less than `max`",
        ),
        (
            "{ dist = \"uniform\", min = 8.0, max = 9.0 }",
            "no probability within the bounds",
        ),
        (
            "{ dist = \"normal\", mean = 40.0, sd = 1.0 }",
            "no probability within the bounds",
        ),
    ] {
        let e = load_err(&format!("{DELTA}prior = {prior}\n[bayes]\n"));
        assert!(e.contains("friction.delta_deg"), "{e}");
        assert!(e.contains("`prior`"), "{e}");
        assert!(e.contains(want), "{want}: {e}");
    }
    let e = load_err(&format!("{DELTA}prior = {{ dist = \"gamma\", k = 2.0 }}\n"));
    assert!(e.contains("gamma"), "{e}");
}

#[test]
fn bad_bayes_settings_are_named() {
    for (body, want) in [
        ("design = 2", "`bayes.design`"),
        ("chains = 1", "`bayes.chains`"),
        ("steps = 10", "`bayes.steps`"),
        ("steps = 1000\nburn_in = 1000", "`bayes.burn_in`"),
        ("batch = 0", "`bayes.batch`"),
        ("sobol_samples = 3", "`bayes.sobol_samples`"),
        // Beyond sobol_burley's 2^16 points: refused at load, not garbage.
        ("sobol_samples = 65537", "`bayes.sobol_samples` = 65537"),
        ("sobol_samples = 65537", "at most 65536"),
    ] {
        let e = load_err(&format!("{DELTA}[bayes]\n{body}\n"));
        assert!(e.contains(want), "{want}: {e}");
    }
    let e = load_err(&format!("{DELTA}[bayes]\ndesing = 30\n"));
    assert!(e.contains("desing"), "{e}");
    for (body, want) in [
        ("area_sigma = 0.0", "`likelihood.area_sigma`"),
        ("runout_sigma_m = -5.0", "`likelihood.runout_sigma_m`"),
        ("volume_sigma = nan", "`likelihood.volume_sigma`"),
        ("flow_volume_sigma = inf", "`likelihood.flow_volume_sigma`"),
    ] {
        let e = load_err(&format!("{DELTA}[bayes]\n[likelihood]\n{body}\n"));
        assert!(e.contains(want), "{want}: {e}");
    }
    let e = load_err(&format!("{DELTA}[bayes]\n[likelihood]\narea_sgima = 0.1\n"));
    assert!(e.contains("area_sgima"), "{e}");
}

/// `likelihood.terms` keeps the named terms of those the site observes (the Gongen twin: the
/// outline, the runout and the volume) and refuses a name the site lacks or an empty list.
#[test]
fn likelihood_terms_choose_the_observations() {
    use granava::calibrate::bayes::likelihood;
    let names = |t: Vec<likelihood::Term>| t.into_iter().map(|t| t.name).collect::<Vec<_>>();
    let d = tempfile::tempdir().unwrap();
    let p = common::calib(
        d.path(),
        &format!("{DELTA}[bayes]\n[likelihood]\nterms = [\"runout\", \"area\"]\n"),
    );
    let cal = granava::calibrate::Calibration::load(&p).unwrap();
    assert_eq!(
        names(likelihood::site_terms(&cal)),
        ["area", "runout", "volume"]
    );
    assert_eq!(names(likelihood::terms(&cal)), ["area", "runout"]);
    let e = load_err(&format!(
        "{DELTA}[bayes]\n[likelihood]\nterms = [\"volum\"]\n"
    ));
    assert!(
        e.contains("`likelihood.terms` names \"volum\"")
            && e.contains("it has: area, runout, volume"),
        "{e}"
    );
    let e = load_err(&format!("{DELTA}[bayes]\n[likelihood]\nterms = []\n"));
    assert!(e.contains("`likelihood.terms` is empty"), "{e}");
}

// ------------------------------------------------------------------------------------------
// End to end
// ------------------------------------------------------------------------------------------

/// A twin of the inclined plane made with Voellmy μ = 0.3; the calibration frees μ and the
/// flocculation constant snow.a_c, which the Voellmy law never reads. The posterior's 90 %
/// interval of μ must contain 0.3 and be under 0.1 wide (a third of the prior's); a_c must be flagged as
/// not constrained. An exact twin: the default "auto" discrepancy must stay off. ~25
/// simulations of ~0.05 s.
#[test]
fn end_to_end_twin_posterior_contains_truth_and_flags_inert_parameter() {
    let d = tempfile::tempdir().unwrap();
    let site = d.path().join("site");
    let scene = root().join("configs/inclined-plane.toml");
    let o = granava()
        .args(["-q", "observe"])
        .arg(&scene)
        .arg("--out")
        .arg(&site)
        .args(["--set", "friction.mu=0.3"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cfg = d.path().join("calib.toml");
    std::fs::write(
        &cfg,
        format!(
            "site = {:?}\n\
             [[parameter]]\nname = \"friction.mu\"\nmin = 0.15\nmax = 0.45\n\
             [[parameter]]\nname = \"snow.a_c\"\nmin = 0.4\nmax = 1.2\n\
             [bayes]\ndesign = 12\nactive = 8\nbatch = 4\nchains = 4\nsteps = 6000\nrerun = 3\nppc = 2\nsobol_samples = 1024\n\
             [likelihood]\nrunout_sigma_m = 10.0\narea_sigma = 0.02\n",
            site.join("site.toml").to_string_lossy()
        ),
    )
    .unwrap();
    let out = d.path().join("out");
    let o = granava()
        .args(["-q", "calibrate"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("25 simulations"), "{stdout}");
    // A twin of the model itself: the predictive check says so, and no misfit is claimed.
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("MISFIT"), "{stderr}");
    assert!(
        stdout.contains("predictive check: 0 of 3 observations outside"),
        "{stdout}"
    );
    let best = std::fs::read_to_string(out.join("best.toml")).unwrap();
    assert!(
        best.contains("# Predictive check: every observation consistent"),
        "{best}"
    );
    assert!(
        stdout.contains("discrepancy: none (\"auto\": the predictive check found every"),
        "{stdout}"
    );

    // posterior.csv: draw, chain, the parameters by dotted name, log_posterior.
    let (h, rows) = read_csv(&out.join(POSTERIOR_FILE));
    assert_eq!(
        h,
        ["draw", "chain", "friction.mu", "snow.a_c", "log_posterior"]
    );
    assert!(rows.len() > 1000 && rows.len() <= 4000, "{}", rows.len());
    let mut mu: Vec<f64> = rows.iter().map(|r| r[2].parse().unwrap()).collect();
    mu.sort_by(f64::total_cmp);
    let q = |p: f64| mu[((mu.len() - 1) as f64 * p) as usize];
    let (lo, hi) = (q(0.05), q(0.95));
    assert!(lo <= 0.3 && 0.3 <= hi, "90 % interval [{lo}, {hi}]");
    // The prior's 90 % interval is 0.27 wide.
    assert!(hi - lo < 0.1, "interval [{lo}, {hi}] too wide");

    // best.toml: a_c flagged, μ not.
    let best = std::fs::read_to_string(out.join("best.toml")).unwrap();
    assert!(
        best.contains("NOT CONSTRAINED by these observations: snow.a_c"),
        "{best}"
    );
    assert!(
        !best.contains("NOT CONSTRAINED by these observations: friction.mu"),
        "{best}"
    );
    let t: toml::Table = toml::from_str(&best).unwrap();
    assert_eq!(
        t["posterior"]["snow.a_c"]["constrained"].as_bool(),
        Some(false)
    );
    assert_eq!(
        t["posterior"]["friction.mu"]["constrained"].as_bool(),
        Some(true)
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("## Bayesian calibration"), "{report}");
    assert!(
        report.contains("log L(θ) = −½ Σ_k (r_k(θ)/σ_k)²"),
        "{report}"
    );

    // trace.csv: every simulation with its phase.
    let (h, rows) = read_csv(&out.join("trace.csv"));
    let ph = h.iter().position(|c| c == "phase").unwrap();
    let count = |p: &str| rows.iter().filter(|r| r[ph] == p).count();
    assert_eq!(
        (
            count("design"),
            count("active"),
            count("rerun"),
            count("ppc")
        ),
        (12, 8, 3, 2)
    );
    let ll = h.iter().position(|c| c == "log_likelihood").unwrap();
    assert!(rows.iter().all(|r| r[ll].parse::<f64>().is_ok()));

    // sobol.csv: a_c moves nothing.
    let (_, rows) = read_csv(&out.join("sobol.csv"));
    for r in rows.iter().filter(|r| r[1] == "snow.a_c") {
        let st: f64 = r[3].parse().unwrap();
        assert!(st.abs() < 0.01, "{r:?}");
    }
    for f in [
        "corner.png",
        "objective.png",
        "best_map.png",
        "emulator.csv",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
}

/// A summary row with what `ridges` reads (name, prior sd, constrained); the rest neutral.
fn summary_row(
    name: &str,
    prior_sd: f64,
    constrained: bool,
) -> granava::calibrate::bayes::ParamSummary {
    granava::calibrate::bayes::ParamSummary {
        name: name.into(),
        prior: String::new(),
        prior_mean: 0.0,
        prior_sd,
        mean: 0.0,
        median: 0.0,
        q05: 0.0,
        q95: 0.0,
        sd: 0.0,
        sd_ratio: 1.0,
        s1_loglik: 0.0,
        st_loglik: 0.0,
        st_max_quantity: 0.0,
        st_max_quantity_low: 0.0,
        rhat: 1.0,
        ess_bulk: 1000.0,
        ess_tail: 1000.0,
        constrained,
        truth: None,
        shift_sd: 0.0,
        against: None,
    }
}

/// Posterior draws, in prior-sd units, of sd `sa` along (1, −1)/√2 and `sb` along (1, 1)/√2,
/// scaled back by the prior sds.
fn ridge_draws(sa: f64, sb: f64, psd: [f64; 2]) -> Vec<granava::calibrate::bayes::Draw> {
    let mut rng = item_rng(11, 0, 0);
    let r = std::f64::consts::FRAC_1_SQRT_2;
    (0..4000)
        .map(|i| {
            let g = |rng: &mut rand::rngs::StdRng| normal_quantile(open_unit(rng));
            let (a, b) = (sa * g(&mut rng), sb * g(&mut rng));
            let z = [r * (a + b), r * (b - a)];
            (i, vec![z[0] * psd[0], z[1] * psd[1]], 0.0)
        })
        .collect()
}

/// The φ′–δ kind of ridge: neither parameter narrowed alone (marginal sd ≈ 0.72 of the prior)
/// but their sum in prior-sd units fixed to 0.2: found, with loadings ±1/√2 and its sd ratio;
/// no ridge where the posterior is only a little narrower in every direction, nor where the
/// narrow direction is a single (constrained) parameter.
#[test]
fn a_ridge_is_found_where_no_parameter_alone_is_constrained() {
    use granava::calibrate::bayes::ridges;
    let rows = [
        summary_row("friction.phi_prime", 0.02, false),
        summary_row("friction.delta_deg", 1.5, false),
    ];
    let found = ridges(&rows, &ridge_draws(1.0, 0.2, [0.02, 1.5]));
    assert_eq!(found.len(), 1, "{found:?}");
    let rd = &found[0];
    assert!((rd.sd_ratio - 0.2).abs() < 0.02, "{rd:?}");
    assert_eq!(rd.loadings.len(), 2);
    for (_, l) in &rd.loadings {
        assert!(
            (l.abs() - std::f64::consts::FRAC_1_SQRT_2).abs() < 0.02,
            "{rd:?}"
        );
    }
    assert!(
        rd.loadings[0].1 > 0.0 && rd.loadings[1].1 > 0.0,
        "a sum: {rd:?}"
    );
    assert!(ridges(&rows, &ridge_draws(0.9, 0.8, [0.02, 1.5])).is_empty());
    // Narrow along one parameter only: that parameter is constrained, there is no ridge.
    let one = [
        summary_row("friction.mu", 0.05, true),
        summary_row("friction.xi", 500.0, false),
    ];
    let mut rng = item_rng(12, 0, 0);
    let draws: Vec<_> = (0..4000)
        .map(|i| {
            let g = |rng: &mut rand::rngs::StdRng| normal_quantile(open_unit(rng));
            (i, vec![0.3 * 0.05 * g(&mut rng), 500.0 * g(&mut rng)], 0.0)
        })
        .collect();
    assert!(ridges(&one, &draws).is_empty());
    // A shift of 1.6 prior sd is "moved", never "use the prior".
    let mut moved = summary_row("release.thickness_m", 0.2, false);
    moved.shift_sd = 1.6;
    assert!(moved.moved());
    moved.shift_sd = -0.4;
    assert!(!moved.moved());
}

/// #38 item 14: a calibration whose emulators are fitted on thousands of simulations says
/// before the first one how long the fits will take and which keys shorten them; a small one
/// says nothing.
#[test]
fn a_large_emulator_fit_is_estimated_before_the_first_simulation() {
    let d = tempfile::tempdir().unwrap();
    let big = common::calib(
        d.path(),
        &format!("{DELTA}[bayes]\ndesign = 2500\nactive = 500\nbatch = 100\n"),
    );
    let o = granava()
        .args(["-q", "calibrate"])
        .arg(&big)
        .args(["--out", "/"])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    let warn = e
        .lines()
        .find(|l| l.contains("the emulators will be fitted"))
        .unwrap_or_else(|| panic!("no estimate: {e}"));
    // One fit after the design and one after each of the 5 batches, on up to 3,000 points.
    assert!(
        warn.contains("fitted 6 times on up to 3000 simulations"),
        "{warn}"
    );
    assert!(
        warn.contains("bayes.design") && warn.contains("bayes.batch"),
        "{warn}"
    );
    // Refused for `--out /` only after the estimate: nothing was simulated.
    assert!(!o.status.success(), "{e}");
    let small = common::calib(d.path(), &format!("{DELTA}[bayes]\ndesign = 30\n"));
    let cal = granava::calibrate::Calibration::load(&small).unwrap();
    assert_eq!(cal.emulator_time_warning(None), None);
}
