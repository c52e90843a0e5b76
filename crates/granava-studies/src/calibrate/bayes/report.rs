//! The outputs of the Bayesian stage: posterior.csv, sobol.csv, emulator.csv, corner.png, the
//! Bayesian section of report.md and what best.toml adds (which values are not constrained,
//! the marginal posteriors). [`crate::calibrate`]'s writer calls them, once per file.

use std::path::Path;

use super::{
    BayesOutcome, CORNER_FILE, EMULATOR_FILE, POSTERIOR_FILE, ParamSummary, SD_RATIO_UNCONSTRAINED,
    SOBOL_FILE, SOBOL_INERT, ppc,
};
use crate::calibrate::CalibError;
use crate::calibrate::file::BayesCfg;
use crate::calibrate::problem::{Calibration, Evaluation, Parameter};
use granava_core::numfmt;
use granava_files::io;
use granava_files::plot;

// ------------------------------------------------------------------------------------------
// posterior.csv, sobol.csv, emulator.csv, corner.png
// ------------------------------------------------------------------------------------------

/// Writes posterior.csv, sobol.csv, emulator.csv, ppc.csv and corner.png into `out`.
pub fn write_files(cal: &Calibration, r: &BayesOutcome, out: &Path) -> Result<(), CalibError> {
    write_csv(&out.join(POSTERIOR_FILE), &posterior_rows(&cal.params, r))?;
    write_csv(&out.join(SOBOL_FILE), &sobol_rows(&cal.params, r))?;
    write_csv(&out.join(EMULATOR_FILE), &emulator_rows(&cal.params, r))?;
    write_csv(&out.join(ppc::PPC_FILE), &ppc::rows(&r.ppc))?;
    write_corner(cal, r, &out.join(CORNER_FILE))
}

fn write_csv(path: &Path, rows: &[Vec<String>]) -> Result<(), CalibError> {
    Ok(io::write_csv_atomic(path, rows)?)
}

/// posterior.csv: draw,chain,<parameters>,log_posterior.
fn posterior_rows(params: &[Parameter], r: &BayesOutcome) -> Vec<Vec<String>> {
    let mut rows = Vec::with_capacity(r.draws.len() + 1);
    let mut h = vec!["draw".to_string(), "chain".to_string()];
    h.extend(params.iter().map(|p| p.name.clone()));
    h.push("log_posterior".into());
    rows.push(h);
    for (i, (c, x, lp)) in r.draws.iter().enumerate() {
        let mut row = vec![i.to_string(), c.to_string()];
        row.extend(x.iter().map(|v| format!("{v}")));
        row.push(format!("{lp}"));
        rows.push(row);
    }
    rows
}

/// sobol.csv: output,parameter,first_order,total, then the bootstrap intervals' ends
/// (first_order_low, first_order_high, total_low, total_high; 95 %) after them, so that the
/// first four columns keep their places.
fn sobol_rows(params: &[Parameter], r: &BayesOutcome) -> Vec<Vec<String>> {
    let mut rows = vec![
        [
            "output",
            "parameter",
            "first_order",
            "total",
            "first_order_low",
            "first_order_high",
            "total_low",
            "total_high",
        ]
        .map(String::from)
        .to_vec(),
    ];
    let outs = std::iter::once(("log_likelihood".to_string(), &r.sobol_loglik)).chain(
        r.terms
            .iter()
            .zip(&r.sobol_terms)
            .map(|(t, s)| (t.name.clone(), s)),
    );
    for (name, s) in outs {
        for (k, p) in params.iter().enumerate() {
            rows.push(vec![
                name.clone(),
                p.name.clone(),
                format!("{:.5}", s.first[k]),
                format!("{:.5}", s.total[k]),
                format!("{:.5}", s.first_ci[k].0),
                format!("{:.5}", s.first_ci[k].1),
                format!("{:.5}", s.total_ci[k].0),
                format!("{:.5}", s.total_ci[k].1),
            ]);
        }
    }
    rows
}

/// emulator.csv: every training point, its leave-one-out prediction.
fn emulator_rows(params: &[Parameter], r: &BayesOutcome) -> Vec<Vec<String>> {
    let mut h = vec!["term".to_string()];
    h.extend(params.iter().map(|p| p.name.clone()));
    h.extend(["simulated", "loo_mean", "loo_sd", "loo_standardized"].map(String::from));
    let mut rows = vec![h];
    for (t, data) in r.terms.iter().zip(&r.emulator_data) {
        for (u, y, m, s) in data {
            let mut row = vec![t.name.clone()];
            row.extend(
                params
                    .iter()
                    .zip(u)
                    .map(|(p, v)| format!("{}", p.from_unit(*v))),
            );
            row.extend([y, m, s, &((y - m) / s.max(1e-300))].map(|v| format!("{v}")));
            rows.push(row);
        }
    }
    rows
}

fn write_corner(cal: &Calibration, r: &BayesOutcome, path: &Path) -> Result<(), CalibError> {
    let params = &cal.params;
    let pdfs: Vec<Box<dyn Fn(f64) -> f64>> = params
        .iter()
        .map(|p| {
            let pr = p.prior;
            Box::new(move |x: f64| pr.ln_pdf(x).exp()) as Box<dyn Fn(f64) -> f64>
        })
        .collect();
    let cps: Vec<plot::CornerParam> = params
        .iter()
        .zip(&r.summary)
        .zip(&pdfs)
        .map(|((p, s), f)| plot::CornerParam {
            name: &p.name,
            lo: p.min,
            hi: p.max,
            prior_pdf: f.as_ref(),
            q05: s.q05,
            q95: s.q95,
            truth: s.truth,
        })
        .collect();
    let xs: Vec<Vec<f64>> = r.draws.iter().map(|d| d.1.clone()).collect();
    plot::corner_png(path, &format!("posterior: {}", cal.site.name), &cps, &xs)?;
    Ok(())
}

// ------------------------------------------------------------------------------------------
// best.toml
// ------------------------------------------------------------------------------------------

/// The lines best.toml starts with: what "best" means here, and each parameter the
/// observations do not constrain.
pub fn best_toml_head(r: &BayesOutcome) -> String {
    let mut head = String::new();
    head.push_str("# Best = the simulation with the highest simulated log posterior (trace.csv `log_likelihood` + log prior).\n");
    let misfit = ppc::warnings(&r.ppc, r.ppc_joint.as_ref());
    for w in &misfit {
        head.push_str(&format!("# {w}.\n"));
    }
    if misfit.is_empty() && r.ppc_runs > 0 {
        head.push_str(&format!(
            "# Predictive check: every observation consistent{} ([predictive_check] below, ppc.csv).\n",
            r.ppc_joint
                .as_ref()
                .map(|j| format!(", joint p = {:.3}", j.p_value))
                .unwrap_or_default()
        ));
    }
    head.push_str(&format!(
        "# {}.\n",
        capitalise(&r.discrepancy.text(r.ppc_runs))
    ));
    for w in r.discrepancy.bound_warnings() {
        head.push_str(&format!("# {w}.\n"));
    }
    for s in &r.summary {
        if let Some(b) = s.against {
            head.push_str(&format!("# AGAINST ITS BOUND: {}.\n", bound_text(s, b)));
        }
        if s.constrained {
            continue;
        }
        if s.moved() {
            head.push_str(&format!(
                "# MOVED, not narrowed: {} (posterior mean {:+.1} prior sd from the prior's, sd ratio {:.2}): the observations push it, so its value here is part of the fit, not the prior; read it with the check above.\n",
                s.name, s.shift_sd, s.sd_ratio
            ));
        } else if r.on_ridge(&s.name) {
            head.push_str(&format!(
                "# ON A RIDGE: {} is not narrowed alone (posterior sd / prior sd = {:.2}), but the observations fix a combination of it with others (RIDGE below): take it with them from one posterior draw, never from the prior on its own.\n",
                s.name, s.sd_ratio
            ));
        } else {
            head.push_str(&format!(
                "# NOT CONSTRAINED by these observations: {} (posterior sd / prior sd = {:.2}, largest total Sobol index {:.3}); its value here is not a result: use the prior.\n",
                s.name, s.sd_ratio, s.st_max_quantity
            ));
        }
    }
    for rd in &r.ridges {
        head.push_str(&format!("# RIDGE: {}.\n", ridge_text(rd)));
    }
    head
}

/// What best.toml ends with: the `[posterior]` table, each parameter's marginal posterior.
pub fn best_toml_posterior(r: &BayesOutcome) -> String {
    let mut post = toml::Table::new();
    for s in &r.summary {
        let mut t = toml::Table::new();
        t.insert("constrained".into(), toml::Value::Boolean(s.constrained));
        for (k, v) in [
            ("median", s.median),
            ("mean", s.mean),
            ("q05", s.q05),
            ("q95", s.q95),
            ("sd", s.sd),
            ("prior_sd", s.prior_sd),
        ] {
            t.insert(k.into(), toml::Value::Float(v));
        }
        post.insert(s.name.clone(), toml::Value::Table(t));
    }
    let mut root = toml::Table::new();
    root.insert("posterior".into(), toml::Value::Table(post));
    if r.ppc_runs > 0 {
        root.insert(
            "predictive_check".into(),
            toml::Value::Table(check_table(r)),
        );
    }
    format!(
        "\n# [posterior]: the marginal posterior of each parameter (median, 5–95 % interval).\n# [predictive_check]: each observation's verdict (ppc.csv) and the joint p-value.\n{}",
        toml::to_string(&root).unwrap_or_default()
    )
}

/// The predictive check's verdicts as a table: per term "consistent", "outside" or "no_runs",
/// the joint p-value and the number of re-runs (best.toml's `[predictive_check]`, the
/// manifest's `checks`).
pub fn check_table(r: &BayesOutcome) -> toml::Table {
    let mut t = toml::Table::new();
    for c in &r.ppc {
        t.insert(
            c.term.clone(),
            toml::Value::String(ppc::verdict(c.consistent).into()),
        );
    }
    if let Some(j) = &r.ppc_joint {
        t.insert("joint_p".into(), toml::Value::Float(j.p_value));
    }
    t.insert("runs".into(), toml::Value::Integer(r.ppc_runs as i64));
    // The terms "auto" gave a discrepancy, with τ: the posterior was drawn with them.
    let mut d = toml::Table::new();
    for sw in &r.discrepancy.switched {
        d.insert(sw.term.clone(), toml::Value::Float(sw.tau));
    }
    t.insert("discrepancy_tau".into(), toml::Value::Table(d));
    t
}

// ------------------------------------------------------------------------------------------
// report.md
// ------------------------------------------------------------------------------------------

/// The Bayesian section of report.md; `ev` are every simulation of the calibration.
pub fn report_section(cal: &Calibration, ev: &[Evaluation], r: &BayesOutcome) -> String {
    let b = cal.file.bayes.clone().unwrap_or_default();
    let mut s = String::new();
    s.push_str("\n## Bayesian calibration\n\n");
    s.push_str(&simulations_md(ev, r));
    s.push_str(&noise_model_md(r, b.inflate));
    s.push_str(&ppc_warning_md(r));
    s.push_str(&emulators_md(r));
    s.push_str(&posterior_md(r, &b));
    s.push_str(&correlations_md(&cal.params, r));
    s.push_str(&warnings_md(&r.summary, &r.ridges));
    s.push_str(&format!(
        "\nRule: *not constrained* when the posterior sd exceeds {SD_RATIO_UNCONSTRAINED} of the prior sd, or the lower end of the 95 % bootstrap interval of the parameter's total Sobol index is below {SOBOL_INERT} for every emulated quantity (the data cannot show it moves any); the values in parentheses are then the prior's, reshaped a little, not a result.\n\n"
    ));
    s.push_str(&sobol_md(&cal.params, r));
    s.push_str(&reruns_md(r));
    s.push_str(&ppc::md(&r.ppc, r.ppc_runs));
    if let Some(j) = &r.ppc_joint {
        s.push_str(&format!(
            "\nJoint check: the posterior predictive p-value of Σ_k (r_k/σ_k)² against χ²_{} over {} re-run draws is **{:.3}**{}.\n",
            j.terms,
            j.runs,
            j.p_value,
            if j.p_value < ppc::JOINT_P_WARN {
                format!(" (below {}: the observations together are out of the model's reach)", ppc::JOINT_P_WARN)
            } else {
                String::new()
            }
        ));
    }
    if let Some(i) = r.best_index {
        s.push_str(&format!(
            "\nBest simulation (highest simulated log posterior): evaluation {i} ({}).\n",
            ev[i].phase
        ));
    }
    s.push_str("\n![posterior](corner.png)\n\n![objective](objective.png)\n\n![best run](best_map.png)\n\nFiles: `posterior.csv` (draw, chain, parameters, log posterior), `sobol.csv`, `emulator.csv` (training points and leave-one-out predictions), `ppc.csv` (the posterior predictive check), `corner.png`.\n");
    s
}

/// How many simulations each stage ran, and every failed one.
fn simulations_md(ev: &[Evaluation], r: &BayesOutcome) -> String {
    let count = |ph: &str| ev.iter().filter(|e| e.phase == ph).count();
    let failed: Vec<&Evaluation> = ev.iter().filter(|e| !e.ok()).collect();
    let mut s = format!(
        "Simulations: {} in all: {} optimiser, {} design (Latin hypercube), {} active learning, {} re-run, {} predictive check; {} failed. Wall time {:.1} s (MCMC {:.2} s).\n\n",
        ev.len(),
        count("optimiser"),
        count("design"),
        count("active"),
        count("rerun"),
        count("ppc"),
        failed.len(),
        r.bayes_wall_s,
        r.mcmc_wall_s
    );
    for e in &failed {
        s.push_str(&format!(
            "- failed simulation {} ({}): {:?} — {}\n",
            e.index, e.phase, e.params, e.status
        ));
    }
    s
}

/// A warning near the top of the section when the predictive check found a misfit.
fn ppc_warning_md(r: &BayesOutcome) -> String {
    let bad: Vec<&str> = r
        .ppc
        .iter()
        .filter(|c| c.consistent == Some(false))
        .map(|c| c.term.as_str())
        .collect();
    if bad.is_empty() {
        return String::new();
    }
    format!(
        "**WARNING: the model cannot fit {}** (posterior predictive check below).\n\n",
        bad.join(", ")
    )
}

fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map_or(String::new(), |f| f.to_uppercase().chain(c).collect())
}

fn noise_model_md(r: &BayesOutcome, inflate: bool) -> String {
    let with_delta = r.terms.iter().any(|t| t.delta_scale.is_some());
    let mut s = String::from(if with_delta {
        "### Noise model\n\nIndependent terms, each Gaussian with the stated σ_k and a model-discrepancy sd δ_k ~ half-normal(τ_k) integrated out: log L(θ) = Σ_k ln ∫ N(r_k(θ); 0, σ_k² + δ²) p(δ) dδ (up to a constant):\n\n| term | emulated quantity | observed | σ_k | τ_k |\n|---|---|---|---|---|\n"
    } else {
        "### Noise model\n\nIndependent Gaussian terms (no discrepancy term: the model taken as exact), log L(θ) = −½ Σ_k (r_k(θ)/σ_k)²:\n\n| term | emulated quantity | observed | σ_k | τ_k |\n|---|---|---|---|---|\n"
    });
    for t in &r.terms {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            t.name,
            t.quantity,
            t.observed(),
            numfmt::table(t.sigma),
            t.delta_scale.map_or("–".into(), numfmt::table)
        ));
    }
    s.push_str(&format!(
        "\n{}.\n",
        capitalise(&r.discrepancy.text(r.ppc_runs))
    ));
    for w in r.discrepancy.bound_warnings() {
        s.push_str(&format!("\n**WARNING:** {w}.\n"));
    }
    for w in &r.noise_warnings {
        s.push_str(&format!("\n**WARNING:** {w}.\n"));
    }
    if !r.left_out.is_empty() {
        s.push_str(&format!(
            "\nLeft out by `likelihood.terms` (observed by the site, not used): {}.\n",
            r.left_out.join(", ")
        ));
    }
    s.push_str(&format!(
        "\nThe MCMC runs on the emulators{}.\n\n",
        if inflate {
            ", each σ_k² inflated by the emulator's predictive variance of a simulation s_k² (latent + nugget: −½ Σ_k [r_k²/(σ_k² + s_k²) + ln(1 + s_k²/σ_k²)] without discrepancy)"
        } else {
            "' means"
        }
    ));
    s
}

/// The standardised leave-one-out rms of a calibrated emulator is 1; outside this range its
/// stated uncertainty is off by more than that factor (issue #35).
pub const LOO_SRMS_RANGE: (f64, f64) = (0.5, 1.5);

/// One warning per emulator whose leave-one-out errors do not match its stated uncertainty:
/// overconfident (standardised rms above the range: the posterior is narrower than the
/// emulator's real error allows) or underconfident (below it: wider than the data need).
pub fn emulator_warnings(fits: &[super::TermFit]) -> Vec<String> {
    let (lo, hi) = LOO_SRMS_RANGE;
    fits.iter()
        .filter(|f| !(lo..=hi).contains(&f.loo.standardized_rms))
        .map(|f| {
            let (what, effect) = if f.loo.standardized_rms > hi {
                ("overconfident", "narrower than the emulator's real error allows")
            } else {
                ("underconfident", "wider than the simulations need")
            };
            format!(
                "EMULATOR: the {} emulator is {what}: its leave-one-out errors are {:.2} of the sd it states (1 when calibrated; {:.0} % of them within ±2σ, RMSE/sd {:.3}; report.md, emulator.csv), so the posterior is {effect}. More design or active simulations usually help",
                f.term.name,
                f.loo.standardized_rms,
                100.0 * f.loo.within_2sd,
                f.loo.relative
            )
        })
        .collect()
}

fn emulators_md(r: &BayesOutcome) -> String {
    let mut s = String::from(
        "### Emulators (leave-one-out)\n\n| term | training points | LOO RMSE | data sd | RMSE / sd | standardised LOO rms | within ±2σ | length scales (unit cube) |\n|---|---|---|---|---|---|---|---|\n",
    );
    for f in &r.fits {
        let ls: Vec<String> = f.length_scales.iter().map(|l| format!("{l:.3}")).collect();
        s.push_str(&format!(
            "| {} | {} | {} | {} | {:.3} | {:.2} | {:.0} % | {} |\n",
            f.term.name,
            f.n,
            numfmt::table(f.loo.rmse),
            numfmt::table(f.loo.data_sd),
            f.loo.relative,
            f.loo.standardized_rms,
            100.0 * f.loo.within_2sd,
            ls.join(", ")
        ));
    }
    for w in emulator_warnings(&r.fits) {
        s.push_str(&format!("\n**Warning:** {w}.\n"));
    }
    s
}

/// The MCMC's settings and the per-parameter posterior table.
fn posterior_md(r: &BayesOutcome, b: &BayesCfg) -> String {
    let acc: Vec<String> = r.acceptance.iter().map(|a| format!("{a:.2}")).collect();
    let mut s = format!(
        "\n### Posterior\n\n{} chains × {} steps ({} burn-in), adaptive Metropolis in logit coordinates; acceptance {}; {} draws kept in `posterior.csv`.\n\n",
        b.chains,
        b.steps,
        b.burn_in(),
        acc.join(", "),
        r.draws.len()
    );
    s.push_str("| parameter | prior | prior sd | posterior median | 90 % interval | posterior sd | sd ratio | R-hat | bulk ESS | tail ESS | truth | verdict |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for p in &r.summary {
        let verdict = if p.constrained {
            "constrained".to_string()
        } else {
            "**not constrained by these observations**".to_string()
        };
        let (med, iv) = if p.constrained {
            (
                numfmt::table(p.median),
                format!("[{}, {}]", numfmt::table(p.q05), numfmt::table(p.q95)),
            )
        } else {
            (
                format!("({})", numfmt::table(p.median)),
                format!("([{}, {}])", numfmt::table(p.q05), numfmt::table(p.q95)),
            )
        };
        s.push_str(&format!(
            "| `{}` | {} | {} | {} | {} | {} | {:.2} | {:.3} | {:.0} | {:.0} | {} | {} |\n",
            p.name,
            p.prior,
            numfmt::table(p.prior_sd),
            med,
            iv,
            numfmt::table(p.sd),
            p.sd_ratio,
            p.rhat,
            p.ess_bulk,
            p.ess_tail,
            p.truth.map_or("–".into(), numfmt::table),
            verdict
        ));
    }
    s
}

/// Correlations of the kept draws, for every pair of parameters.
fn correlations_md(params: &[Parameter], r: &BayesOutcome) -> String {
    let d = params.len();
    if !(d >= 2 && r.draws.len() > 2) {
        return String::new();
    }
    let n = r.draws.len() as f64;
    let mean: Vec<f64> = (0..d)
        .map(|k| r.draws.iter().map(|x| x.1[k]).sum::<f64>() / n)
        .collect();
    let cv = |a: usize, b: usize| {
        r.draws
            .iter()
            .map(|x| (x.1[a] - mean[a]) * (x.1[b] - mean[b]))
            .sum::<f64>()
            / n
    };
    let mut pairs = Vec::new();
    for a in 0..d {
        for b in a + 1..d {
            let c = cv(a, b) / (cv(a, a) * cv(b, b)).sqrt().max(1e-300);
            pairs.push(format!("`{}`–`{}` {c:.2}", params[a].name, params[b].name));
        }
    }
    format!(
        "\nPosterior correlations: {}. A strong correlation means the observations constrain a combination of the two (a ridge), not each alone.\n",
        pairs.join(", ")
    )
}

/// Posteriors against a bound, R̂ too large, ESS too small.
/// "the posterior of X lies against its upper bound …", with the range and what to do.
fn bound_text(p: &ParamSummary, b: super::Bound) -> String {
    let which = match b {
        super::Bound::Upper => "upper",
        super::Bound::Lower => "lower",
    };
    format!(
        "the posterior of `{}` lies against its {which} bound ({}, 5–95 % [{}, {}]{}): the observations ask for values beyond its range; widen it if it is not a physical limit, or suspect the model (or the terrain) rather than the parameter",
        p.name,
        numfmt::table(if b == super::Bound::Upper {
            p.q95
        } else {
            p.q05
        }),
        numfmt::table(p.q05),
        numfmt::table(p.q95),
        if p.constrained {
            ""
        } else {
            "; not constrained, but piled against the bound"
        }
    )
}

/// "the data fix 0.71·z(a) − 0.70·z(b) …" for a ridge, z in prior sd.
pub fn ridge_text(rd: &super::Ridge) -> String {
    let terms: Vec<String> = rd
        .loadings
        .iter()
        .enumerate()
        .map(|(i, (n, l))| {
            let sign = if *l < 0.0 {
                "− "
            } else if i > 0 {
                "+ "
            } else {
                ""
            };
            format!("{sign}{:.2}·z(`{n}`)", l.abs())
        })
        .collect();
    format!(
        "the observations fix the combination {} (z: the parameter in prior sd; its posterior sd {:.2} of the prior's) though not each of them alone: a ridge, on which the parameters trade off",
        terms.join(" "),
        rd.sd_ratio
    )
}

fn warnings_md(summary: &[ParamSummary], ridges: &[super::Ridge]) -> String {
    let mut s = String::new();
    for p in summary {
        if let Some(b) = p.against {
            s.push_str(&format!("\n**Warning:** {}.\n", bound_text(p, b)));
        }
        if !p.constrained && p.moved() {
            s.push_str(&format!(
                "\n**Warning:** `{}` is not narrowed (sd ratio {:.2}) but moved: its posterior mean lies {:+.1} prior sd from the prior's. The observations push it; its values are part of the fit, not the prior.\n",
                p.name, p.sd_ratio, p.shift_sd
            ));
        }
    }
    for rd in ridges {
        s.push_str(&format!("\n**Ridge:** {}.\n", ridge_text(rd)));
    }
    for p in summary {
        if p.rhat > 1.01 {
            s.push_str(&format!(
                "\n**Warning:** R-hat of `{}` is {:.3} > 1.01: the chains have not mixed; run more steps.\n",
                p.name, p.rhat
            ));
        }
        for (what, e) in [("bulk", p.ess_bulk), ("tail", p.ess_tail)] {
            if !(e >= 400.0) {
                s.push_str(&format!(
                    "\n**Warning:** the {what} ESS of `{}` is {e:.0} < 400: the posterior's {} are noisy; run more steps.\n",
                    p.name,
                    if what == "bulk" { "median and sd" } else { "5–95 % interval ends" }
                ));
            }
        }
    }
    s
}

/// The Sobol table: each index with its 95 % bootstrap interval, and how the rule uses it.
fn sobol_md(params: &[Parameter], r: &BayesOutcome) -> String {
    use super::sensitivity::{BOOTSTRAP_REPLICATES, CI_LEVEL};
    let mut s = format!(
        "### Sobol indices (emulator means over the prior)\n\nEach index with its {:.0} % bootstrap interval over the {} base rows ({BOOTSTRAP_REPLICATES} replicates, no new evaluations). A parameter counts as moving a quantity only when the lower end of its ST interval is at least {SOBOL_INERT}.\n\n| output | ",
        100.0 * CI_LEVEL,
        r.sobol_loglik.samples
    );
    s.push_str(
        &params
            .iter()
            .map(|p| format!("S1 `{0}` | ST `{0}`", p.name))
            .collect::<Vec<_>>()
            .join(" | "),
    );
    s.push_str(" |\n|---|");
    s.push_str(&"---|---|".repeat(params.len()));
    s.push('\n');
    let outs = std::iter::once(("log L", &r.sobol_loglik)).chain(
        r.terms
            .iter()
            .zip(&r.sobol_terms)
            .map(|(t, x)| (t.name.as_str(), x)),
    );
    for (name, x) in outs {
        s.push_str(&format!("| {name} |"));
        for k in 0..params.len() {
            let (f, t) = (x.first_ci[k], x.total_ci[k]);
            s.push_str(&format!(
                " {:.3} [{:.3}, {:.3}] | {:.3} [{:.3}, {:.3}] |",
                x.first[k], f.0, f.1, x.total[k], t.0, t.1
            ));
        }
        s.push('\n');
    }
    s
}

fn reruns_md(r: &BayesOutcome) -> String {
    let mut s = String::from(
        "\n### Re-runs of the best posterior candidates\n\n| evaluation | parameters | emulated log L (± sd) | simulated log L |\n|---|---|---|---|\n",
    );
    for rr in &r.reruns {
        let xs: Vec<String> = rr.params.iter().map(|v| numfmt::table(*v)).collect();
        s.push_str(&format!(
            "| {} | {} | {:.3} ± {:.3} | {} |\n",
            rr.index,
            xs.join(", "),
            rr.emulated_log_lik,
            rr.emulated_sd,
            rr.simulated_log_lik
                .map_or("failed".into(), |v| format!("{v:.3}"))
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::super::TermFit;
    use super::super::gp::LooSummary;
    use super::super::likelihood::{Term, TermKind};
    use super::*;

    fn fit(name: &str, srms: f64) -> TermFit {
        TermFit {
            term: Term {
                name: name.into(),
                quantity: String::new(),
                kind: TermKind::Runout { obs_m: 0.0 },
                sigma: 10.0,
                delta_scale: None,
            },
            n: 40,
            loo: LooSummary {
                rmse: 1.0,
                data_sd: 10.0,
                relative: 0.1,
                standardized_rms: srms,
                within_2sd: 0.9,
            },
            length_scales: vec![1.0],
            nugget: 0.0,
        }
    }

    /// An emulator whose leave-one-out errors are 0.27 or 2.1 of the sd it states is named as
    /// under- or overconfident; one within [0.5, 1.5] (the main job's are 0.99–1.06) is not.
    #[test]
    fn emulators_with_a_wrong_uncertainty_are_named() {
        let w = emulator_warnings(&[fit("area", 0.99), fit("volume", 0.27), fit("runout", 2.1)]);
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(
            w[0].starts_with("EMULATOR: the volume emulator is underconfident"),
            "{}",
            w[0]
        );
        assert!(
            w[1].starts_with("EMULATOR: the runout emulator is overconfident"),
            "{}",
            w[1]
        );
        assert!(emulator_warnings(&[fit("area", 0.5), fit("runout", 1.5)]).is_empty());
    }
}
