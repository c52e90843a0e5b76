//! Bayesian calibration (the `[bayes]` section of a calibration file): priors, a stated
//! likelihood, Gaussian-process emulators trained on a Latin hypercube and refined by active
//! learning, MCMC on the emulated posterior with R̂ and ESS, the best candidates re-run on the
//! solver, and Sobol indices that say which parameters the observations constrain at all.
//!
//! ```toml
//! [[parameter]]
//! name = "friction.delta_deg"
//! min = 1.0
//! max = 6.0
//! prior = { dist = "normal", mean = 3.0, sd = 1.5 }   # sampling::Dist; truncated to [min, max]
//!                                                      # default: uniform on [min, max]
//! [bayes]
//! design = 30        # Latin hypercube simulations (in prior probability space), seeded
//! active = 20        # active-learning simulations, `batch` at a time (run in parallel)
//! batch = 4
//! chains = 4
//! steps = 4000       # per chain, burn-in included
//! burn_in = 2000     # default steps / 2
//! seed = 1
//! rerun = 5          # best posterior candidates re-run on the solver
//! sobol_samples = 4096
//! inflate = true     # add the emulator's predictive variance to σ_k²
//!
//! [likelihood]       # Gaussian, independent terms, one σ per observed quantity
//! area_sigma = 0.05        # on 1 − soft CSI (dimensionless)
//! runout_sigma_m = 25.0    # on the runout along the thalweg (m)
//! volume_sigma = 0.05      # on ln(deposit volume); default σ/value, or 0.05 (no σ), 0.1 (range)
//! flow_volume_sigma = 0.1  # on ln(volume at a time) of each `flow_volumes` entry
//! ```
//!
//! **Which stages run.** `[optimiser]` alone (or neither section): the optimiser, as before.
//! `[bayes]` alone: the Bayesian calibration alone. Both: the optimiser first, then the
//! Bayesian calibration, whose emulators also train on the optimiser's simulations.
//!
//! **Noise model.** Every observation the site has gives one residual r_k(θ): the area term
//! r = 1 − soft CSI (needs an outline), the runout r = s_sim − s_obs along the thalweg (needs a
//! runout point; a run reaching no thalweg cell has s_sim = 0), the deposit volume
//! r = ln V − ln V_obs (a value) or the distance of ln V outside [ln min, ln max] (a range: 0
//! inside), and one r = ln V(t) − ln V_obs(t) per `flow_volumes` entry. They are independent
//! and Gaussian:  log L(θ) = −½ Σ_k (r_k(θ)/σ_k)².
//!
//! **Emulator.** Each term's simulated quantity (1 − soft CSI, s_sim, ln V, ln V(t)) is
//! emulated by its own GP ([`gp`]) on the unit-cube coordinates of the parameters. With
//! `inflate`, the emulated log-likelihood is −½ Σ_k [r_k(m_k)²/(σ_k² + s_k²) + ln(1 + s_k²/σ_k²)]
//! (m_k, s_k² the GP's mean and variance): the marginal likelihood of the observation with the
//! emulator's uncertainty integrated out, so the posterior does not trust the emulator where it
//! has not seen the solver. Failed simulations are left out of the training and listed.
//!
//! **Active learning.** After the design: a short MCMC on the emulated posterior, then `batch`
//! of its draws with the largest predictive variance of log L (a posterior draw is where the
//! posterior mass is), at least 0.05 apart (unit cube) from each other and from the training
//! points, are simulated; the emulators are refitted; until `active` simulations are done.
//!
//! **MCMC.** [`mcmc`]: adaptive Metropolis in logit coordinates z (x = min + (max − min)σ(z),
//! with the log-Jacobian), one chain per `chains` from prior draws. R̂ and ESS per parameter;
//! the report warns when R̂ > 1.01 or ESS < 400.
//!
//! **Constrained or not.** A parameter is reported *not constrained by these observations*
//! when its posterior sd is more than 0.7 of its prior sd, or when its total Sobol index is
//! below 0.05 for every emulated observed quantity (it moves none of them); otherwise
//! constrained. Sobol indices ([`sensitivity`]) are computed from the emulators' means over
//! the prior, for log L and for each quantity.

pub mod corner;
pub mod gp;
pub mod mcmc;
pub mod sensitivity;

use std::fs::{File, OpenOptions};
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::calibrate::{
    self, CalibError, Calibration, Evaluation, FAILED_PENALTY, Measured, Outcome, Parameter,
};
use crate::io::{self, IoError};
use crate::metrics;
use crate::sampling::{Design, Dist, design_point, item_rng, open_unit};
use crate::site::{TRUTH_FILE, Volume};
use gp::{Gp, LooSummary};
use mcmc::{Chains, McmcSettings};
use sensitivity::SobolIndices;

/// File names written by the Bayesian calibration.
pub const POSTERIOR_FILE: &str = "posterior.csv";
pub const SOBOL_FILE: &str = "sobol.csv";
pub const EMULATOR_FILE: &str = "emulator.csv";
pub const CORNER_FILE: &str = "corner.png";

/// Posterior sd / prior sd above which a parameter counts as not constrained.
pub const SD_RATIO_UNCONSTRAINED: f64 = 0.7;
/// Total Sobol index below which a parameter moves an emulated quantity too little to matter.
pub const SOBOL_INERT: f64 = 0.05;
/// Most rows of posterior.csv.
pub const MAX_POSTERIOR_ROWS: usize = 4000;

// ------------------------------------------------------------------------------------------
// Settings
// ------------------------------------------------------------------------------------------

/// The `[bayes]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BayesCfg {
    pub design: usize,
    pub active: usize,
    pub batch: usize,
    pub chains: usize,
    pub steps: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub burn_in: Option<usize>,
    pub seed: u64,
    pub rerun: usize,
    pub sobol_samples: usize,
    pub inflate: bool,
}

impl Default for BayesCfg {
    fn default() -> Self {
        Self {
            design: 30,
            active: 20,
            batch: 4,
            chains: 4,
            steps: 4000,
            burn_in: None,
            seed: 1,
            rerun: 5,
            sobol_samples: 4096,
            inflate: true,
        }
    }
}

impl BayesCfg {
    pub fn burn_in(&self) -> usize {
        self.burn_in.unwrap_or(self.steps / 2)
    }

    /// Checks the settings for `n` free parameters; the message names the key.
    pub fn validate(&self, n: usize) -> Result<(), String> {
        let least = (n + 2).max(4);
        if self.design < least {
            return Err(format!(
                "`bayes.design` = {} is too small: the emulator needs at least {least} design simulations for {n} parameters (about 10 per parameter is a good start)",
                self.design
            ));
        }
        if self.active > 0 && self.batch == 0 {
            return Err("`bayes.batch` must be at least 1".into());
        }
        if self.chains < 2 {
            return Err(format!(
                "`bayes.chains` must be at least 2 (R-hat compares chains), got {}",
                self.chains
            ));
        }
        if self.steps < 100 {
            return Err(format!(
                "`bayes.steps` must be at least 100, got {}",
                self.steps
            ));
        }
        let b = self.burn_in();
        if b >= self.steps || self.steps - b < 20 {
            return Err(format!(
                "`bayes.burn_in` = {b} must leave at least 20 of the {} steps after it",
                self.steps
            ));
        }
        if self.sobol_samples < 64 {
            return Err(format!(
                "`bayes.sobol_samples` must be at least 64, got {}",
                self.sobol_samples
            ));
        }
        Ok(())
    }
}

/// The `[likelihood]` section: the noise model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LikelihoodCfg {
    pub area_sigma: f64,
    pub runout_sigma_m: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub volume_sigma: Option<f64>,
    pub flow_volume_sigma: f64,
}

impl Default for LikelihoodCfg {
    fn default() -> Self {
        Self {
            area_sigma: 0.05,
            runout_sigma_m: 25.0,
            volume_sigma: None,
            flow_volume_sigma: 0.1,
        }
    }
}

impl LikelihoodCfg {
    pub fn validate(&self) -> Result<(), String> {
        let pos = |k: &str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(format!(
                    "`likelihood.{k}` must be a positive finite number, got {v}"
                ))
            }
        };
        pos("area_sigma", self.area_sigma)?;
        pos("runout_sigma_m", self.runout_sigma_m)?;
        pos("flow_volume_sigma", self.flow_volume_sigma)?;
        if let Some(v) = self.volume_sigma {
            pos("volume_sigma", v)?;
        }
        Ok(())
    }
}

/// A prior truncated to [min, max].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Prior {
    pub dist: Dist,
    pub min: f64,
    pub max: f64,
    cdf_lo: f64,
    mass: f64,
}

impl Prior {
    /// `dist` (default uniform on [min, max]) truncated to [min, max]; it must have mass there.
    pub fn new(dist: Option<Dist>, min: f64, max: f64) -> Result<Prior, String> {
        let dist = dist.unwrap_or(Dist::Uniform { min, max });
        dist.validate()?;
        let cdf_lo = dist.cdf(min);
        let mass = dist.cdf(max) - cdf_lo;
        if !(mass > 1e-6) {
            let (a, b) = dist.support();
            return Err(format!(
                "{dist:?} has no probability within the bounds [min, max] = [{min}, {max}] (its mass there is {mass:.2e}; its support is [{a}, {b}]): put the prior inside the bounds"
            ));
        }
        Ok(Prior {
            dist,
            min,
            max,
            cdf_lo,
            mass,
        })
    }
    /// ln density of the truncated prior; −∞ outside [min, max].
    pub fn ln_pdf(&self, x: f64) -> f64 {
        if !(x >= self.min && x <= self.max) {
            return f64::NEG_INFINITY;
        }
        self.dist.ln_pdf(x) - self.mass.ln()
    }
    /// The quantile function of the truncated prior.
    pub fn quantile(&self, u: f64) -> f64 {
        self.dist
            .quantile(self.cdf_lo + u.clamp(0.0, 1.0) * self.mass)
            .clamp(self.min, self.max)
    }
    /// Mean and sd (by quadrature of the quantile function).
    pub fn mean_sd(&self) -> (f64, f64) {
        let n = 2000;
        let xs: Vec<f64> = (0..n)
            .map(|k| self.quantile((k as f64 + 0.5) / n as f64))
            .collect();
        let m = xs.iter().sum::<f64>() / n as f64;
        let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n as f64;
        (m, v.sqrt())
    }
    /// A short description, e.g. "uniform(0.02, 0.1)".
    pub fn describe(&self) -> String {
        let d = match self.dist {
            Dist::Uniform { min, max } => format!("uniform({min}, {max})"),
            Dist::Normal { mean, sd } => format!("normal({mean}, {sd})"),
            Dist::TruncNormal { mean, sd, min, max } => {
                format!("truncnormal({mean}, {sd}, {min}, {max})")
            }
            Dist::LogNormal { mu, sigma } => format!("lognormal({mu}, {sigma})"),
            Dist::Triangular { min, mode, max } => format!("triangular({min}, {mode}, {max})"),
        };
        if matches!(self.dist, Dist::Uniform { min, max } if min == self.min && max == self.max) {
            d
        } else {
            format!("{d} on [{}, {}]", self.min, self.max)
        }
    }
}

// ------------------------------------------------------------------------------------------
// Likelihood terms
// ------------------------------------------------------------------------------------------

#[derive(Clone, Debug, PartialEq)]
pub enum TermKind {
    /// 1 − soft CSI.
    Area,
    /// Simulated runout (m) against the observed one.
    Runout { obs_m: f64 },
    /// ln of the deposit volume against [lo, hi] (lo = hi for a value).
    Volume { lo: f64, hi: f64 },
    /// ln of the volume at the i-th `flow_volumes` time.
    FlowVolume { i: usize, obs: f64 },
}

/// One residual term of the likelihood.
#[derive(Clone, Debug)]
pub struct Term {
    pub name: String,
    /// What the emulator of this term models.
    pub quantity: String,
    pub kind: TermKind,
    pub sigma: f64,
}

impl Term {
    /// The simulated quantity of an evaluation (None when failed or missing).
    pub fn quantity_of(&self, e: &Evaluation) -> Option<f64> {
        let r = e.report.as_ref()?;
        let v = match &self.kind {
            TermKind::Area => 1.0 - r.soft_csi?,
            TermKind::Runout { .. } => r.sim_runout_m.unwrap_or(0.0),
            TermKind::Volume { .. } => r.sim_volume_m3.filter(|v| *v > 0.0)?.ln(),
            TermKind::FlowVolume { i, .. } => {
                let v = *e.flow_volumes_m3.get(*i)?;
                if v > 0.0 { v.ln() } else { return None }
            }
        };
        v.is_finite().then_some(v)
    }
    /// The residual of a quantity value, and its derivative.
    pub fn residual(&self, y: f64) -> (f64, f64) {
        match &self.kind {
            TermKind::Area => (y, 1.0),
            TermKind::Runout { obs_m } => (y - obs_m, 1.0),
            TermKind::Volume { lo, hi } => {
                if y < *lo {
                    (y - lo, 1.0)
                } else if y > *hi {
                    (y - hi, 1.0)
                } else {
                    (0.0, 0.0)
                }
            }
            TermKind::FlowVolume { obs, .. } => (y - obs, 1.0),
        }
    }
    fn observed(&self) -> String {
        match &self.kind {
            TermKind::Area => "outline (1 − soft CSI → 0)".into(),
            TermKind::Runout { obs_m } => format!("runout {obs_m:.1} m"),
            TermKind::Volume { lo, hi } if lo == hi => format!("{:.4e} m³", lo.exp()),
            TermKind::Volume { lo, hi } => format!("{:.3e}–{:.3e} m³", lo.exp(), hi.exp()),
            TermKind::FlowVolume { obs, .. } => format!("{:.4e} m³", obs.exp()),
        }
    }
}

/// The likelihood's terms for a calibration's site.
pub fn terms(cal: &Calibration) -> Vec<Term> {
    let lk = &cal.file.likelihood;
    let mut t = Vec::new();
    if cal.site.affected.is_some() {
        t.push(Term {
            name: "area".into(),
            quantity: "1 − soft CSI".into(),
            kind: TermKind::Area,
            sigma: lk.area_sigma,
        });
    }
    if let Some(o) = cal.obs_runout_m {
        t.push(Term {
            name: "runout".into(),
            quantity: "runout along the thalweg (m)".into(),
            kind: TermKind::Runout { obs_m: o },
            sigma: lk.runout_sigma_m,
        });
    }
    match cal.site.deposit_volume {
        Some(Volume::Value { value_m3, sigma_m3 }) if value_m3 > 0.0 => {
            let s = lk.volume_sigma.unwrap_or(if sigma_m3 > 0.0 {
                sigma_m3 / value_m3
            } else {
                0.05
            });
            t.push(Term {
                name: "volume".into(),
                quantity: "ln deposit volume".into(),
                kind: TermKind::Volume {
                    lo: value_m3.ln(),
                    hi: value_m3.ln(),
                },
                sigma: s,
            });
        }
        Some(Volume::Range { min_m3, max_m3 }) if min_m3 > 0.0 => t.push(Term {
            name: "volume".into(),
            quantity: "ln deposit volume".into(),
            kind: TermKind::Volume {
                lo: min_m3.ln(),
                hi: max_m3.ln(),
            },
            sigma: lk.volume_sigma.unwrap_or(0.1),
        }),
        _ => {}
    }
    for (i, fv) in cal.site.flow_volumes.iter().enumerate() {
        if fv.volume_m3 > 0.0 {
            t.push(Term {
                name: format!("flow_volume_{:.0}s", fv.t_s),
                quantity: format!("ln volume at {} s", fv.t_s),
                kind: TermKind::FlowVolume {
                    i,
                    obs: fv.volume_m3.ln(),
                },
                sigma: lk.flow_volume_sigma,
            });
        }
    }
    t
}

/// The simulated log-likelihood of an evaluation (None when a term is missing).
pub fn log_likelihood(terms: &[Term], e: &Evaluation) -> Option<f64> {
    let mut s = 0.0;
    for t in terms {
        let (r, _) = t.residual(t.quantity_of(e)?);
        s -= 0.5 * (r / t.sigma).powi(2);
    }
    Some(s)
}

/// Log prior density of parameter values.
pub fn log_prior(params: &[Parameter], x: &[f64]) -> f64 {
    params.iter().zip(x).map(|(p, v)| p.prior.ln_pdf(*v)).sum()
}

// ------------------------------------------------------------------------------------------
// The emulated posterior
// ------------------------------------------------------------------------------------------

/// The emulators of every term.
pub struct Emulator {
    pub terms: Vec<Term>,
    pub gps: Vec<Gp>,
    pub inflate: bool,
}

fn logistic(z: f64) -> f64 {
    metrics::logistic(z)
}

fn logit(u: f64) -> f64 {
    let u = u.clamp(1e-12, 1.0 - 1e-12);
    (u / (1.0 - u)).ln()
}

impl Emulator {
    /// Fits one GP per term on the successful evaluations.
    pub fn fit(
        params: &[Parameter],
        terms: &[Term],
        evals: &[Evaluation],
        inflate: bool,
    ) -> Result<Emulator, String> {
        let gps: Result<Vec<Gp>, String> = terms
            .par_iter()
            .map(|t| {
                let (mut x, mut y) = (Vec::new(), Vec::new());
                for e in evals {
                    if let Some(q) = t.quantity_of(e) {
                        x.push(unit(params, &e.params));
                        y.push(q);
                    }
                }
                Gp::fit(&x, &y).map_err(|m| format!("emulator of `{}`: {m}", t.name))
            })
            .collect();
        Ok(Emulator {
            terms: terms.to_vec(),
            gps: gps?,
            inflate,
        })
    }

    /// Emulated log-likelihood at unit-cube point `u`, and its predictive variance.
    pub fn log_lik(&self, u: &[f64]) -> (f64, f64) {
        let (mut ll, mut var) = (0.0, 0.0);
        for (t, g) in self.terms.iter().zip(&self.gps) {
            let (m, s2) = g.predict(u);
            let (r, dr) = t.residual(m);
            let sig2 = t.sigma * t.sigma;
            if self.inflate {
                ll -= 0.5 * (r * r / (sig2 + s2) + (1.0 + s2 / sig2).ln());
            } else {
                ll -= 0.5 * r * r / sig2;
            }
            var += (r * r * dr * dr * s2 + 0.5 * s2 * s2 * dr * dr) / (sig2 * sig2);
        }
        (ll, var)
    }

    /// Emulated log-likelihood from the GP means only (no inflation).
    pub fn log_lik_mean(&self, u: &[f64]) -> f64 {
        self.terms
            .iter()
            .zip(&self.gps)
            .map(|(t, g)| -0.5 * (t.residual(g.mean(u)).0 / t.sigma).powi(2))
            .sum()
    }
}

/// Unit-cube coordinates of parameter values.
pub fn unit(params: &[Parameter], x: &[f64]) -> Vec<f64> {
    params.iter().zip(x).map(|(p, v)| p.to_unit(*v)).collect()
}

fn from_z(params: &[Parameter], z: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let u: Vec<f64> = z.iter().map(|v| logistic(*v)).collect();
    let x = params
        .iter()
        .zip(&u)
        .map(|(p, u)| p.from_unit(*u))
        .collect();
    (u, x)
}

/// Log posterior in logit coordinates z (Jacobian included).
fn log_post_z(params: &[Parameter], em: &Emulator, z: &[f64]) -> f64 {
    let (u, x) = from_z(params, z);
    let mut lp = 0.0;
    for ((p, xi), zi) in params.iter().zip(&x).zip(z) {
        let l = p.prior.ln_pdf(*xi);
        if !l.is_finite() {
            return f64::NEG_INFINITY;
        }
        // dx/dz = (max − min) σ(z)(1 − σ(z)); ln σ(z) + ln(1 − σ(z)) = −|z| − 2 ln(1 + e^{−|z|}).
        let a = zi.abs();
        lp += l + (p.max - p.min).ln() - a - 2.0 * (-a).exp().ln_1p();
    }
    let ll = em.log_lik(&u).0;
    if !ll.is_finite() {
        return f64::NEG_INFINITY;
    }
    lp + ll
}

fn prior_starts(params: &[Parameter], n: usize, seed: u64, stream: u64) -> Vec<Vec<f64>> {
    (0..n)
        .map(|c| {
            let mut rng = item_rng(seed, stream, c as u64);
            params
                .iter()
                .map(|p| logit(p.to_unit(p.prior.quantile(open_unit(&mut rng)))))
                .collect()
        })
        .collect()
}

fn sample_posterior(
    params: &[Parameter],
    em: &Emulator,
    chains: usize,
    s: &McmcSettings,
    start_stream: u64,
) -> Chains {
    let starts = prior_starts(params, chains, s.seed, start_stream);
    let f = |z: &[f64]| log_post_z(params, em, z);
    mcmc::adaptive_metropolis(&f, &starts, s)
}

fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q).powi(2)).sum()
}

// ------------------------------------------------------------------------------------------
// The run
// ------------------------------------------------------------------------------------------

/// Per-parameter posterior summary.
#[derive(Clone, Debug)]
pub struct ParamSummary {
    pub name: String,
    pub prior: String,
    pub prior_mean: f64,
    pub prior_sd: f64,
    pub mean: f64,
    pub median: f64,
    pub q05: f64,
    pub q95: f64,
    pub sd: f64,
    pub sd_ratio: f64,
    pub s1_loglik: f64,
    pub st_loglik: f64,
    /// Largest total index over the emulated observed quantities.
    pub st_max_quantity: f64,
    pub rhat: f64,
    pub ess: f64,
    pub constrained: bool,
    pub truth: Option<f64>,
}

/// One re-run candidate: emulated against simulated.
#[derive(Clone, Debug)]
pub struct Rerun {
    pub index: usize,
    pub params: Vec<f64>,
    pub emulated_log_lik: f64,
    pub emulated_sd: f64,
    pub simulated_log_lik: Option<f64>,
}

/// Emulator quality of one term.
#[derive(Clone, Debug)]
pub struct TermFit {
    pub term: Term,
    pub n: usize,
    pub loo: LooSummary,
    pub length_scales: Vec<f64>,
    pub nugget: f64,
}

/// A training point and its leave-one-out prediction: (unit-cube inputs, simulated, LOO
/// mean, LOO sd).
pub type LooPoint = (Vec<f64>, f64, f64, f64);

/// The result of a Bayesian calibration.
pub struct BayesOutcome {
    /// Every simulation (optimiser, design, active, rerun), in index order.
    pub outcome: Outcome,
    pub terms: Vec<Term>,
    pub fits: Vec<TermFit>,
    pub summary: Vec<ParamSummary>,
    /// Kept, thinned draws: (chain, values, log posterior in x space).
    pub draws: Vec<(usize, Vec<f64>, f64)>,
    pub acceptance: Vec<f64>,
    pub sobol_loglik: SobolIndices,
    pub sobol_terms: Vec<SobolIndices>,
    pub reruns: Vec<Rerun>,
    /// Index of the best simulation (highest simulated log posterior).
    pub best_index: Option<usize>,
    pub bayes_wall_s: f64,
    pub mcmc_wall_s: f64,
    /// Per term: every training point's (unit-cube inputs, simulated, LOO mean, LOO sd).
    pub emulator_data: Vec<Vec<LooPoint>>,
    pub truth: Option<Vec<Option<f64>>>,
}

struct Sim<'a> {
    cal: &'a Calibration,
    terms: &'a [Term],
    evals: Vec<Evaluation>,
    trace: csv::Writer<File>,
    progress: &'a (dyn Fn(&Evaluation, f64) + Sync),
    best_j: f64,
}

impl Sim<'_> {
    /// Simulates `points` in parallel; records them in index order.
    fn run(&mut self, points: &[Vec<f64>], phase: &'static str) -> Result<(), CalibError> {
        let chunk = 2 * rayon::current_num_threads().max(1);
        for part in points.chunks(chunk) {
            self.run_part(part, phase)?;
        }
        Ok(())
    }

    fn run_part(&mut self, points: &[Vec<f64>], phase: &'static str) -> Result<(), CalibError> {
        let first = self.evals.len();
        let cal = self.cal;
        let progress = self.progress;
        let results: Vec<(Result<Measured, String>, f64)> = points
            .par_iter()
            .map(|x| {
                let t0 = Instant::now();
                let r = cal.evaluate(x);
                (r, t0.elapsed().as_secs_f64())
            })
            .collect();
        for (k, ((res, wall_s), x)) in results.into_iter().zip(points).enumerate() {
            let mut ev = match res {
                Ok(m) => Evaluation {
                    index: first + k,
                    params: x.clone(),
                    report: Some(m.report),
                    objective: m.objective,
                    wall_s,
                    status: "ok".into(),
                    phase,
                    flow_volumes_m3: m.flow_volumes_m3,
                    log_likelihood: None,
                },
                Err(e) => Evaluation {
                    index: first + k,
                    params: x.clone(),
                    report: None,
                    objective: FAILED_PENALTY,
                    wall_s,
                    status: format!("failed: {e}"),
                    phase,
                    flow_volumes_m3: Vec::new(),
                    log_likelihood: None,
                },
            };
            ev.log_likelihood = log_likelihood(self.terms, &ev);
            calibrate::write_trace_row(&mut self.trace, &ev)
                .map_err(|e| CalibError::Optimiser(format!("cannot write the trace: {e}")))?;
            if ev.ok() {
                self.best_j = self.best_j.min(ev.objective);
            }
            progress(&ev, self.best_j);
            self.evals.push(ev);
        }
        Ok(())
    }
}

/// Reads the twin's truth (`truth.toml` next to the site, its `[overrides]`), if any.
pub fn read_truth(cal: &Calibration) -> Option<Vec<Option<f64>>> {
    let p = cal.site.path.parent()?.join(TRUTH_FILE);
    let t: toml::Table = toml::from_str(&std::fs::read_to_string(p).ok()?).ok()?;
    let ov = t.get("overrides")?.as_table()?;
    let mut any = false;
    let v: Vec<Option<f64>> = cal
        .params
        .iter()
        .map(|p| {
            let r = ov
                .get(&p.name)
                .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)));
            // A parameter the twin did not override has the scene's own value.
            let r = r.or_else(|| scene_value(cal, &p.name));
            any |= r.is_some();
            r
        })
        .collect();
    any.then_some(v)
}

fn scene_value(cal: &Calibration, name: &str) -> Option<f64> {
    let t: toml::Table =
        toml::from_str(&std::fs::read_to_string(&cal.site.scene_path).ok()?).ok()?;
    let mut v = toml::Value::Table(t);
    for k in name.split('.') {
        v = v.as_table()?.get(k)?.clone();
    }
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

fn quantile_sorted(s: &[f64], q: f64) -> f64 {
    if s.is_empty() {
        return f64::NAN;
    }
    let pos = q * (s.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos.fract());
    if i + 1 < s.len() {
        s[i] * (1.0 - f) + s[i + 1] * f
    } else {
        s[i]
    }
}

const STREAM_AL_START: u64 = 0xA11;
const STREAM_FINAL_START: u64 = 0xF17;

/// Runs the calibration (the optimiser first when the file has one), writing `trace.csv`
/// into `out` as it goes.
pub fn run(
    cal: &Calibration,
    out: &Path,
    max_evaluations: Option<usize>,
    progress: &(dyn Fn(&Evaluation, f64) + Sync),
) -> Result<BayesOutcome, CalibError> {
    let b = cal
        .file
        .bayes
        .clone()
        .ok_or_else(|| CalibError::Optimiser("no [bayes] section".into()))?;
    let t0 = Instant::now();
    let trace_path = out.join(calibrate::TRACE_FILE);
    let terms = terms(cal);
    if terms.is_empty() {
        return Err(CalibError::Invalid {
            path: cal.path.clone(),
            msg: "the site observes nothing the likelihood can use (an outline, a runout point on the thalweg, a deposit volume or flow volumes)".into(),
        });
    }
    let params = &cal.params;
    let d = params.len();
    let mut evals = Vec::new();
    let mut stop = String::new();
    if cal.has_optimiser {
        let r = cal.run(&trace_path, max_evaluations, progress)?;
        stop = format!("optimiser: {}; ", r.stop);
        evals = r.evaluations;
        for e in &mut evals {
            e.log_likelihood = log_likelihood(&terms, e);
        }
    } else {
        let f = File::create(&trace_path).map_err(|e| IoError::Io {
            path: trace_path.clone(),
            action: "create the trace",
            source: e,
        })?;
        let mut w = csv::Writer::from_writer(f);
        w.write_record(calibrate::trace_header(params))
            .and_then(|_| w.flush().map_err(csv::Error::from))
            .map_err(|e| CalibError::Optimiser(format!("cannot write the trace: {e}")))?;
    }
    let f = OpenOptions::new()
        .append(true)
        .open(&trace_path)
        .map_err(|e| IoError::Io {
            path: trace_path.clone(),
            action: "append to the trace",
            source: e,
        })?;
    let best_j = evals
        .iter()
        .filter(|e| e.ok())
        .map(|e| e.objective)
        .fold(FAILED_PENALTY, f64::min);
    let mut sim = Sim {
        cal,
        terms: &terms,
        evals,
        trace: csv::WriterBuilder::new().has_headers(false).from_writer(f),
        progress,
        best_j,
    };

    // 1. Latin hypercube in prior probability space.
    let design: Vec<Vec<f64>> = (0..b.design)
        .map(|i| {
            let u = design_point(Design::LatinHypercube, b.seed, b.design, i, d);
            params
                .iter()
                .zip(&u)
                .map(|(p, u)| p.prior.quantile(*u))
                .collect()
        })
        .collect();
    sim.run(&design, "design")?;
    let fit = |evals: &[Evaluation]| {
        Emulator::fit(params, &terms, evals, b.inflate).map_err(CalibError::Optimiser)
    };
    let mut em = fit(&sim.evals)?;

    // 2. Active learning.
    let mut done = 0;
    let mut round = 0u64;
    while done < b.active {
        let k = b.batch.min(b.active - done);
        let s = McmcSettings {
            steps: 1500,
            burn_in: 750,
            seed: b.seed.wrapping_add(1000 + round),
            init_scale: 0.3,
        };
        let ch = sample_posterior(params, &em, b.chains, &s, STREAM_AL_START + round);
        let mut cands: Vec<(f64, Vec<f64>)> = ch
            .draws
            .iter()
            .flat_map(|c| c.iter().step_by(5))
            .map(|z| {
                let (u, _) = from_z(params, z);
                (em.log_lik(&u).1, u)
            })
            .collect();
        cands.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut taken: Vec<Vec<f64>> = sim
            .evals
            .iter()
            .filter(|e| e.ok())
            .map(|e| unit(params, &e.params))
            .collect();
        let mut chosen = Vec::new();
        let min_d2 = 0.05f64.powi(2);
        for (_, u) in &cands {
            if chosen.len() >= k {
                break;
            }
            if taken.iter().all(|t| dist2(t, u) >= min_d2) {
                taken.push(u.clone());
                chosen.push(u.clone());
            }
        }
        // Too few far-enough candidates: take the highest-variance ones anyway.
        for (_, u) in &cands {
            if chosen.len() >= k {
                break;
            }
            if chosen.iter().all(|c| dist2(c, u) > 1e-8) {
                chosen.push(u.clone());
            }
        }
        let pts: Vec<Vec<f64>> = chosen
            .iter()
            .map(|u| params.iter().zip(u).map(|(p, v)| p.from_unit(*v)).collect())
            .collect();
        if pts.is_empty() {
            break;
        }
        sim.run(&pts, "active")?;
        done += pts.len();
        round += 1;
        em = fit(&sim.evals)?;
    }

    // 3. The posterior.
    let tm = Instant::now();
    let s = McmcSettings {
        steps: b.steps,
        burn_in: b.burn_in(),
        seed: b.seed,
        init_scale: 0.3,
    };
    let ch = sample_posterior(params, &em, b.chains, &s, STREAM_FINAL_START);
    let mcmc_wall_s = tm.elapsed().as_secs_f64();
    let kept = ch.draws.first().map_or(0, |c| c.len());
    let thin = (b.chains * kept).div_ceil(MAX_POSTERIOR_ROWS).max(1);
    let mut draws: Vec<(usize, Vec<f64>, f64)> = Vec::new();
    let mut xs_chains: Vec<Vec<Vec<f64>>> = Vec::new();
    for (c, chain) in ch.draws.iter().enumerate() {
        let mut xc = Vec::new();
        for (k, z) in chain.iter().enumerate() {
            let (u, x) = from_z(params, z);
            if k % thin == 0 {
                let lp = log_prior(params, &x) + em.log_lik(&u).0;
                draws.push((c, x.clone(), lp));
            }
            xc.push(x);
        }
        xs_chains.push(xc);
    }

    // 4. Re-run the best candidates.
    let mut order: Vec<usize> = (0..draws.len()).collect();
    order.sort_by(|a, b| draws[*b].2.total_cmp(&draws[*a].2));
    let mut picks: Vec<Vec<f64>> = Vec::new();
    for i in order {
        if picks.len() >= b.rerun {
            break;
        }
        let u = unit(params, &draws[i].1);
        if picks
            .iter()
            .all(|p| dist2(&unit(params, p), &u) >= 0.02f64.powi(2))
        {
            picks.push(draws[i].1.clone());
        }
    }
    let first_rerun = sim.evals.len();
    sim.run(&picks, "rerun")?;
    let reruns: Vec<Rerun> = picks
        .iter()
        .enumerate()
        .map(|(k, x)| {
            let (ll, var) = em.log_lik(&unit(params, x));
            Rerun {
                index: first_rerun + k,
                params: x.clone(),
                emulated_log_lik: ll,
                emulated_sd: var.sqrt(),
                simulated_log_lik: sim.evals[first_rerun + k].log_likelihood,
            }
        })
        .collect();
    sim.trace
        .flush()
        .map_err(|e| CalibError::Optimiser(format!("cannot write the trace: {e}")))?;

    // 5. Sobol indices of the emulated log L and of each emulated quantity, over the prior.
    let nt = terms.len();
    let sob_f = |u: &[f64]| -> Vec<f64> {
        let x: Vec<f64> = params
            .iter()
            .zip(u)
            .map(|(p, v)| p.prior.quantile(*v))
            .collect();
        let uu = unit(params, &x);
        let mut out = vec![em.log_lik_mean(&uu)];
        out.extend(em.gps.iter().map(|g| g.mean(&uu)));
        out
    };
    let mut sob = sensitivity::sobol_indices(&sob_f, d, nt + 1, b.sobol_samples, b.seed ^ 0x50B0);
    let sobol_terms = sob.split_off(1);
    let sobol_loglik = sob.remove(0);

    // 6. Summaries.
    let truth = read_truth(cal);
    let summary: Vec<ParamSummary> = params
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let per_chain: Vec<Vec<f64>> = xs_chains
                .iter()
                .map(|c| c.iter().map(|x| x[k]).collect())
                .collect();
            let mut all: Vec<f64> = per_chain.iter().flatten().copied().collect();
            all.sort_by(f64::total_cmp);
            let n = all.len() as f64;
            let mean = all.iter().sum::<f64>() / n;
            let sd = (all.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
            let (pm, psd) = p.prior.mean_sd();
            let st_max = sobol_terms
                .iter()
                .map(|s| s.total[k])
                .fold(f64::NEG_INFINITY, f64::max);
            let ratio = sd / psd;
            ParamSummary {
                name: p.name.clone(),
                prior: p.prior.describe(),
                prior_mean: pm,
                prior_sd: psd,
                mean,
                median: quantile_sorted(&all, 0.5),
                q05: quantile_sorted(&all, 0.05),
                q95: quantile_sorted(&all, 0.95),
                sd,
                sd_ratio: ratio,
                s1_loglik: sobol_loglik.first[k],
                st_loglik: sobol_loglik.total[k],
                st_max_quantity: st_max,
                rhat: mcmc::rank_rhat(&per_chain),
                ess: mcmc::ess(&per_chain),
                constrained: ratio <= SD_RATIO_UNCONSTRAINED && st_max >= SOBOL_INERT,
                truth: truth.as_ref().and_then(|t| t[k]),
            }
        })
        .collect();
    let fits: Vec<TermFit> = terms
        .iter()
        .zip(&em.gps)
        .map(|(t, g)| TermFit {
            term: t.clone(),
            n: g.data().0.len(),
            loo: g.loo_summary(),
            length_scales: g.hyper.ln_len.iter().map(|l| l.exp()).collect(),
            nugget: g.hyper.ln_nugget.exp() * g.y_scale * g.y_scale,
        })
        .collect();
    let emulator_data = em
        .gps
        .iter()
        .map(|g| {
            let (x, y) = g.data();
            x.iter()
                .zip(y)
                .zip(g.loo())
                .map(|((u, y), (m, v))| (u.clone(), *y, m, v.sqrt()))
                .collect()
        })
        .collect();

    // 7. The best simulation: highest simulated log posterior.
    let evals = std::mem::take(&mut sim.evals);
    let best_index = evals
        .iter()
        .filter_map(|e| Some((e.index, e.log_likelihood? + log_prior(params, &e.params))))
        .filter(|(_, v)| v.is_finite())
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i);
    let best = match best_index {
        Some(i) => cal.evaluate(&evals[i].params).ok().map(|m| (i, m)),
        None => None,
    };
    let n_active = evals.iter().filter(|e| e.phase == "active").count();
    stop.push_str(&format!(
        "{} design + {n_active} active + {} re-run simulations",
        b.design,
        picks.len()
    ));
    let wall_s = t0.elapsed().as_secs_f64();
    let outcome = Outcome {
        evaluations: evals,
        best,
        stop,
        wall_s,
        geom: cal.site.geom.clone(),
        method: if cal.has_optimiser {
            format!(
                "{:?}, then Bayesian (GP emulators, active learning, adaptive Metropolis)",
                cal.file.optimiser.method
            )
        } else {
            "Bayesian (GP emulators, active learning, adaptive Metropolis)".into()
        },
    };
    Ok(BayesOutcome {
        outcome,
        terms,
        fits,
        summary,
        draws,
        acceptance: ch.acceptance,
        sobol_loglik,
        sobol_terms,
        reruns,
        best_index,
        bayes_wall_s: wall_s,
        mcmc_wall_s,
        emulator_data,
        truth,
    })
}

// ------------------------------------------------------------------------------------------
// Outputs
// ------------------------------------------------------------------------------------------

fn csv_err(path: &Path, e: impl std::fmt::Display) -> CalibError {
    CalibError::Invalid {
        path: path.to_path_buf(),
        msg: format!("cannot write: {e}"),
    }
}

fn write_csv(path: &Path, rows: &[Vec<String>]) -> Result<(), CalibError> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.write_record(r).map_err(|e| csv_err(path, e))?;
    }
    let bytes = w.into_inner().map_err(|e| csv_err(path, e))?;
    io::write_bytes_atomic(path, &bytes)?;
    Ok(())
}

/// Writes every output: those of the optimiser's writer (best.toml, report.md, objective.png,
/// best_map.png, calibration.resolved.toml), the full trace (with log-likelihoods), then
/// posterior.csv, sobol.csv, emulator.csv, corner.png, the Bayesian section of report.md and
/// best.toml's posterior summary.
pub fn write_outputs(
    cal: &Calibration,
    r: &BayesOutcome,
    out: &Path,
    version: &str,
) -> Result<(), CalibError> {
    calibrate::write_outputs(cal, &r.outcome, out, version)?;
    let params = &cal.params;

    // trace.csv again, complete (the optimiser's rows now have their log-likelihood).
    let trace_path = out.join(calibrate::TRACE_FILE);
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(calibrate::trace_header(params))
        .map_err(|e| csv_err(&trace_path, e))?;
    for e in &r.outcome.evaluations {
        calibrate::write_trace_row(&mut w, e).map_err(|e| csv_err(&trace_path, e))?;
    }
    let bytes = w.into_inner().map_err(|e| csv_err(&trace_path, e))?;
    io::write_bytes_atomic(&trace_path, &bytes)?;

    // posterior.csv: draw,chain,<parameters>,log_posterior.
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
    write_csv(&out.join(POSTERIOR_FILE), &rows)?;

    // sobol.csv
    let mut rows = vec![vec![
        "output".to_string(),
        "parameter".into(),
        "first_order".into(),
        "total".into(),
    ]];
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
            ]);
        }
    }
    write_csv(&out.join(SOBOL_FILE), &rows)?;

    // emulator.csv: every training point, its leave-one-out prediction.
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
    write_csv(&out.join(EMULATOR_FILE), &rows)?;

    // corner.png
    let pdfs: Vec<Box<dyn Fn(f64) -> f64>> = params
        .iter()
        .map(|p| {
            let pr = p.prior;
            Box::new(move |x: f64| pr.ln_pdf(x).exp()) as Box<dyn Fn(f64) -> f64>
        })
        .collect();
    let cps: Vec<corner::CornerParam> = params
        .iter()
        .zip(&r.summary)
        .zip(&pdfs)
        .map(|((p, s), f)| corner::CornerParam {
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
    corner::corner_png(
        &out.join(CORNER_FILE),
        &format!("posterior: {}", cal.site.name),
        &cps,
        &xs,
    )?;

    // report.md: the Bayesian section.
    let rp = out.join(calibrate::REPORT_FILE);
    let mut text = std::fs::read_to_string(&rp).unwrap_or_default();
    text.push_str(&report_section(cal, r));
    io::write_bytes_atomic(&rp, text.as_bytes())?;

    // best.toml: say which values the observations do not constrain, and add the posterior.
    let bp = out.join(calibrate::BEST_FILE);
    if let Ok(best) = std::fs::read_to_string(&bp) {
        let mut head = String::new();
        let un: Vec<&ParamSummary> = r.summary.iter().filter(|s| !s.constrained).collect();
        head.push_str("# Best = the simulation with the highest simulated log posterior (trace.csv `log_likelihood` + log prior).\n");
        for s in &un {
            head.push_str(&format!(
                "# NOT CONSTRAINED by these observations: {} (posterior sd / prior sd = {:.2}, largest total Sobol index {:.3}); its value here is not a result: use the prior.\n",
                s.name, s.sd_ratio, s.st_max_quantity
            ));
        }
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
        let text = format!(
            "{head}{best}\n# [posterior]: the marginal posterior of each parameter (median, 5–95 % interval).\n{}",
            toml::to_string(&root).unwrap_or_default()
        );
        io::write_bytes_atomic(&bp, text.as_bytes())?;
    }
    Ok(())
}

fn g(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

fn report_section(cal: &Calibration, r: &BayesOutcome) -> String {
    let b = cal.file.bayes.clone().unwrap_or_default();
    let mut s = String::new();
    let ev = &r.outcome.evaluations;
    let count = |ph: &str| ev.iter().filter(|e| e.phase == ph).count();
    let failed: Vec<&Evaluation> = ev.iter().filter(|e| !e.ok()).collect();
    s.push_str("\n## Bayesian calibration\n\n");
    s.push_str(&format!(
        "Simulations: {} in all: {} optimiser, {} design (Latin hypercube), {} active learning, {} re-run; {} failed. Wall time {:.1} s (MCMC {:.2} s).\n\n",
        ev.len(),
        count("optimiser"),
        count("design"),
        count("active"),
        count("rerun"),
        failed.len(),
        r.bayes_wall_s,
        r.mcmc_wall_s
    ));
    for e in &failed {
        s.push_str(&format!(
            "- failed simulation {} ({}): {:?} — {}\n",
            e.index, e.phase, e.params, e.status
        ));
    }
    s.push_str("### Noise model\n\nIndependent Gaussian terms, log L(θ) = −½ Σ_k (r_k(θ)/σ_k)²:\n\n| term | emulated quantity | observed | σ_k |\n|---|---|---|---|\n");
    for t in &r.terms {
        s.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            t.name,
            t.quantity,
            t.observed(),
            g(t.sigma)
        ));
    }
    s.push_str(&format!(
        "\nThe MCMC runs on the emulators{}.\n\n",
        if b.inflate {
            ", each σ_k² inflated by the emulator's predictive variance (−½ Σ_k [r_k²/(σ_k² + s_k²) + ln(1 + s_k²/σ_k²)])"
        } else {
            "' means"
        }
    ));
    s.push_str("### Emulators (leave-one-out)\n\n| term | training points | LOO RMSE | data sd | RMSE / sd | standardised LOO rms | within ±2σ | length scales (unit cube) |\n|---|---|---|---|---|---|---|---|\n");
    for f in &r.fits {
        let ls: Vec<String> = f.length_scales.iter().map(|l| format!("{l:.3}")).collect();
        s.push_str(&format!(
            "| {} | {} | {} | {} | {:.3} | {:.2} | {:.0} % | {} |\n",
            f.term.name,
            f.n,
            g(f.loo.rmse),
            g(f.loo.data_sd),
            f.loo.relative,
            f.loo.standardized_rms,
            100.0 * f.loo.within_2sd,
            ls.join(", ")
        ));
    }
    let acc: Vec<String> = r.acceptance.iter().map(|a| format!("{a:.2}")).collect();
    s.push_str(&format!(
        "\n### Posterior\n\n{} chains × {} steps ({} burn-in), adaptive Metropolis in logit coordinates; acceptance {}; {} draws kept in `posterior.csv`.\n\n",
        b.chains,
        b.steps,
        b.burn_in(),
        acc.join(", "),
        r.draws.len()
    ));
    s.push_str("| parameter | prior | prior sd | posterior median | 90 % interval | posterior sd | sd ratio | R-hat | ESS | truth | verdict |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    for p in &r.summary {
        let verdict = if p.constrained {
            "constrained".to_string()
        } else {
            "**not constrained by these observations**".to_string()
        };
        let (med, iv) = if p.constrained {
            (g(p.median), format!("[{}, {}]", g(p.q05), g(p.q95)))
        } else {
            (
                format!("({})", g(p.median)),
                format!("([{}, {}])", g(p.q05), g(p.q95)),
            )
        };
        s.push_str(&format!(
            "| `{}` | {} | {} | {} | {} | {} | {:.2} | {:.3} | {:.0} | {} | {} |\n",
            p.name,
            p.prior,
            g(p.prior_sd),
            med,
            iv,
            g(p.sd),
            p.sd_ratio,
            p.rhat,
            p.ess,
            p.truth.map_or("–".into(), g),
            verdict
        ));
    }
    // Correlations of the kept draws.
    let d = cal.params.len();
    if d >= 2 && r.draws.len() > 2 {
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
                pairs.push(format!(
                    "`{}`–`{}` {c:.2}",
                    cal.params[a].name, cal.params[b].name
                ));
            }
        }
        s.push_str(&format!(
            "\nPosterior correlations: {}. A strong correlation means the observations constrain a combination of the two (a ridge), not each alone.\n",
            pairs.join(", ")
        ));
    }
    for (p, q) in r.summary.iter().zip(&cal.params) {
        let span = q.max - q.min;
        if p.constrained && (p.q95 > q.max - 0.02 * span || p.q05 < q.min + 0.02 * span) {
            let which = if p.q95 > q.max - 0.02 * span {
                "upper"
            } else {
                "lower"
            };
            s.push_str(&format!(
                "\n**Warning:** the posterior of `{}` lies against its {which} bound: the observations ask for values outside [{}, {}]; widen the bounds if they are not physical limits, or suspect the model (or the terrain) rather than the parameter.\n",
                p.name, q.min, q.max
            ));
        }
    }
    for p in &r.summary {
        if p.rhat > 1.01 {
            s.push_str(&format!(
                "\n**Warning:** R-hat of `{}` is {:.3} > 1.01: the chains have not mixed; run more steps.\n",
                p.name, p.rhat
            ));
        }
        if p.ess < 400.0 {
            s.push_str(&format!(
                "\n**Warning:** ESS of `{}` is {:.0} < 400: the posterior summaries are noisy; run more steps.\n",
                p.name, p.ess
            ));
        }
    }
    s.push_str(&format!(
        "\nRule: *not constrained* when the posterior sd exceeds {SD_RATIO_UNCONSTRAINED} of the prior sd, or the parameter's total Sobol index is below {SOBOL_INERT} for every emulated quantity; the values in parentheses are then the prior's, reshaped a little, not a result.\n\n"
    ));
    s.push_str("### Sobol indices (emulator means over the prior)\n\n| output | ");
    s.push_str(
        &cal.params
            .iter()
            .map(|p| format!("S1 `{0}` | ST `{0}`", p.name))
            .collect::<Vec<_>>()
            .join(" | "),
    );
    s.push_str(" |\n|---|");
    s.push_str(&"---|---|".repeat(cal.params.len()));
    s.push('\n');
    let outs = std::iter::once(("log L", &r.sobol_loglik)).chain(
        r.terms
            .iter()
            .zip(&r.sobol_terms)
            .map(|(t, x)| (t.name.as_str(), x)),
    );
    for (name, x) in outs {
        s.push_str(&format!("| {name} |"));
        for k in 0..cal.params.len() {
            s.push_str(&format!(" {:.3} | {:.3} |", x.first[k], x.total[k]));
        }
        s.push('\n');
    }
    s.push_str("\n### Re-runs of the best posterior candidates\n\n| evaluation | parameters | emulated log L (± sd) | simulated log L |\n|---|---|---|---|\n");
    for rr in &r.reruns {
        let xs: Vec<String> = rr.params.iter().map(|v| g(*v)).collect();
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
    if let Some(i) = r.best_index {
        s.push_str(&format!(
            "\nBest simulation (highest simulated log posterior): evaluation {i} ({}).\n",
            ev[i].phase
        ));
    }
    s.push_str("\n![posterior](corner.png)\n\n![objective](objective.png)\n\n![best run](best_map.png)\n\nFiles: `posterior.csv` (draw, chain, parameters, log posterior), `sobol.csv`, `emulator.csv` (training points and leave-one-out predictions), `corner.png`.\n");
    s
}
