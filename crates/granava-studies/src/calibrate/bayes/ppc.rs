//! The posterior predictive check: `[bayes] ppc` posterior draws re-run on the solver (phase
//! "ppc" in trace.csv), and per observation the range of the simulated quantity they give
//! against the observed value. An observation outside the predictive 5–95 % range widened by
//! [`PPC_WIDEN_SIGMA`] σ_k on each side is one the model does not produce at any value the
//! posterior allows: the report says so, and `ppc.csv` carries the verdict.
//!
//! The band is widened by the stated σ_k only, not by any discrepancy δ_k, and under
//! `discrepancy = "auto"` the check runs on the posterior without one: the check decides which
//! terms get a discrepancy, and must say that the model cannot fit whatever a discrepancy then
//! absorbs.

use super::likelihood::Term;
use super::quantile_sorted;
use crate::calibrate::problem::Evaluation;
use granava_core::numfmt;

/// File of the check's verdicts.
pub const PPC_FILE: &str = "ppc.csv";
/// σ_k the predictive 5–95 % range is widened by on each side (≈ 95 % of the stated noise).
pub const PPC_WIDEN_SIGMA: f64 = 2.0;

/// The check of one observation.
#[derive(Clone, Debug)]
pub struct PpcTerm {
    pub term: String,
    pub quantity: String,
    /// The observed value (or range) in the units of the quantity.
    pub observed_lo: f64,
    pub observed_hi: f64,
    /// Successful re-runs with this quantity.
    pub n: usize,
    pub sim_q05: f64,
    pub sim_median: f64,
    pub sim_q95: f64,
    pub sigma: f64,
    /// Distance of the observation outside [q05, q95], in σ_k (0 inside).
    pub distance_sigma: f64,
    /// `None` when no re-run gave the quantity.
    pub consistent: Option<bool>,
}

/// The check of every term from the "ppc" re-runs `evals`.
pub fn check(terms: &[Term], evals: &[Evaluation]) -> Vec<PpcTerm> {
    terms
        .iter()
        .map(|t| {
            let mut q: Vec<f64> = evals.iter().filter_map(|e| t.quantity_of(e)).collect();
            q.sort_by(f64::total_cmp);
            let (lo, hi) = t.observed_interval();
            let (q05, q50, q95) = (
                quantile_sorted(&q, 0.05),
                quantile_sorted(&q, 0.5),
                quantile_sorted(&q, 0.95),
            );
            let gap = (q05 - hi).max(lo - q95).max(0.0);
            let distance_sigma = gap / t.sigma;
            PpcTerm {
                term: t.name.clone(),
                quantity: t.quantity.clone(),
                observed_lo: lo,
                observed_hi: hi,
                n: q.len(),
                sim_q05: q05,
                sim_median: q50,
                sim_q95: q95,
                sigma: t.sigma,
                distance_sigma,
                consistent: (!q.is_empty()).then_some(distance_sigma <= PPC_WIDEN_SIGMA),
            }
        })
        .collect()
}

/// The joint check over every term: the posterior predictive p-value of the discrepancy
/// T(y, θ) = Σ_k (r_k/σ_k)² (Gelman, Meng & Stern 1996). Replicated data drawn from the stated
/// likelihood at a draw θ_j have T ~ χ²_K exactly, so p_j = P(χ²_K ≥ T(y_obs, θ_j)) and the
/// p-value is their mean over the re-run draws. Like the per-term check it uses the stated σ_k
/// alone, not the discrepancy: a small p says the observations together are not what the model
/// gives at any allowed value, even where each term alone passes.
#[derive(Clone, Debug, PartialEq)]
pub struct PpcJoint {
    /// Re-runs that gave every term's quantity.
    pub runs: usize,
    /// K: the number of terms.
    pub terms: usize,
    pub p_value: f64,
}

/// The joint p-value below which calibrate warns.
pub const JOINT_P_WARN: f64 = 0.05;

/// The joint check of `terms` from the "ppc" re-runs `evals`; None without terms or re-runs.
pub fn joint(terms: &[Term], evals: &[Evaluation]) -> Option<PpcJoint> {
    use statrs::distribution::{ChiSquared, ContinuousCDF};
    let chi2 = ChiSquared::new(terms.len() as f64).ok()?;
    let p: Vec<f64> = evals
        .iter()
        .filter_map(|e| {
            terms
                .iter()
                .map(|t| {
                    t.quantity_of(e)
                        .map(|q| (t.residual(q).0 / t.sigma).powi(2))
                })
                .sum::<Option<f64>>()
        })
        .map(|t| chi2.sf(t))
        .collect();
    (!p.is_empty()).then(|| PpcJoint {
        runs: p.len(),
        terms: terms.len(),
        p_value: p.iter().sum::<f64>() / p.len() as f64,
    })
}

/// One console line per term outside the check, naming it, by how far, and what to do.
pub fn warnings(checks: &[PpcTerm], joint: Option<&PpcJoint>) -> Vec<String> {
    let mut w: Vec<String> = checks
        .iter()
        .filter(|c| c.consistent == Some(false))
        .map(|c| {
            format!(
                "MISFIT: the model cannot fit the {} observation: its {} {} lies {:.1} σ beyond the 5–95 % range [{}, {}] that the posterior's draws simulate (ppc.csv). The posterior is then a compromise of a model that cannot reach it, not a measurement: check the observation and its σ, widen the prior ranges, or change the law",
                c.term,
                c.quantity,
                numfmt::table(if c.sim_q05 > c.observed_hi {
                    c.observed_hi
                } else {
                    c.observed_lo
                }),
                c.distance_sigma,
                numfmt::table(c.sim_q05),
                numfmt::table(c.sim_q95),
            )
        })
        .collect();
    if let Some(j) = joint.filter(|j| j.p_value < JOINT_P_WARN) {
        w.push(format!(
            "MISFIT: the observations together: joint predictive p-value {:.3} (Σ(r/σ)² against χ²_{}, {} re-run draws) is below {JOINT_P_WARN}: the model does not give these observations at once at any value the posterior allows",
            j.p_value, j.terms, j.runs
        ));
    }
    w
}

/// The verdict word of ppc.csv.
pub fn verdict(c: Option<bool>) -> &'static str {
    match c {
        Some(true) => "consistent",
        Some(false) => "outside",
        None => "no_runs",
    }
}

/// ppc.csv: one row per observation.
pub fn rows(checks: &[PpcTerm]) -> Vec<Vec<String>> {
    let mut rows = vec![
        [
            "term",
            "observed_lo",
            "observed_hi",
            "n",
            "sim_q05",
            "sim_median",
            "sim_q95",
            "sigma",
            "distance_sigma",
            "verdict",
        ]
        .map(String::from)
        .to_vec(),
    ];
    for c in checks {
        let mut r = vec![c.term.clone()];
        r.extend([c.observed_lo, c.observed_hi].map(|v| format!("{v}")));
        r.push(c.n.to_string());
        r.extend(
            [
                c.sim_q05,
                c.sim_median,
                c.sim_q95,
                c.sigma,
                c.distance_sigma,
            ]
            .map(|v| format!("{v}")),
        );
        r.push(verdict(c.consistent).into());
        rows.push(r);
    }
    rows
}

/// The check's section of report.md.
pub fn md(checks: &[PpcTerm], runs: usize) -> String {
    if runs == 0 {
        return String::new();
    }
    let mut s = format!(
        "\n### Posterior predictive check\n\n{runs} random posterior draws re-run on the solver (trace.csv phase `ppc`). An observation is *outside* when it lies more than {PPC_WIDEN_SIGMA} σ_k beyond the simulated 5–95 % range (`ppc.csv`).\n\n| term | quantity | observed | simulated 5 % / median / 95 % | σ_k | beyond the range (σ_k) | verdict |\n|---|---|---|---|---|---|---|\n"
    );
    for c in checks {
        let obs = if c.observed_lo == c.observed_hi {
            numfmt::table(c.observed_lo)
        } else {
            format!(
                "{}–{}",
                numfmt::table(c.observed_lo),
                numfmt::table(c.observed_hi)
            )
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} / {} / {} | {} | {:.1} | {} |\n",
            c.term,
            c.quantity,
            obs,
            numfmt::table(c.sim_q05),
            numfmt::table(c.sim_median),
            numfmt::table(c.sim_q95),
            numfmt::table(c.sigma),
            c.distance_sigma,
            verdict(c.consistent)
        ));
    }
    let bad: Vec<&str> = checks
        .iter()
        .filter(|c| c.consistent == Some(false))
        .map(|c| c.term.as_str())
        .collect();
    if bad.is_empty() {
        s.push_str("\nEvery observation lies within what the posterior's simulations produce.\n");
    } else {
        s.push_str(&format!(
            "\n**WARNING: the model cannot reproduce {}**: no value the posterior allows simulates {} within {PPC_WIDEN_SIGMA} σ. The posterior is then the best compromise of a wrong model, not a measurement of the parameters (where a discrepancy term was switched on for {}, its width is that term's, not the data's: see the noise model above).\n",
            bad.join(", "),
            if bad.len() == 1 { "it" } else { "them" },
            if bad.len() == 1 { "it" } else { "them" }
        ));
    }
    s
}
