//! The emulated posterior: one GP ([`super::gp`]) per likelihood term, the emulated
//! log-likelihood (with the emulator's variance, under `inflate`), and the log posterior in the
//! logit coordinates the MCMC walks in.

use rayon::prelude::*;

use super::gp::Gp;
use super::likelihood::Term;
use super::mcmc::{self, Chains, McmcSettings};
use crate::calibrate::CalibError;
use crate::calibrate::problem::Evaluation;
use crate::calibrate::problem::{LOGIT_EPS_MCMC, Parameter, logistic, logit};
use crate::sampling::{item_rng, open_unit};

/// The emulators of every term.
pub struct Emulator {
    pub terms: Vec<Term>,
    pub gps: Vec<Gp>,
    pub inflate: bool,
}

impl Emulator {
    /// Fits one GP per term on the successful evaluations.
    pub fn fit(
        params: &[Parameter],
        terms: &[Term],
        evals: &[Evaluation],
        inflate: bool,
    ) -> Result<Emulator, CalibError> {
        let gps: Result<Vec<Gp>, CalibError> = terms
            .par_iter()
            .map(|t| {
                let (mut x, mut y) = (Vec::new(), Vec::new());
                for e in evals {
                    if let Some(q) = t.quantity_of(e) {
                        x.push(unit(params, &e.params));
                        y.push(q);
                    }
                }
                Gp::fit(&x, &y).map_err(|msg| CalibError::Emulator {
                    term: t.name.clone(),
                    msg: msg.to_string(),
                })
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

/// Unit-cube coordinates and parameter values of logit coordinates `z`.
pub fn from_z(params: &[Parameter], z: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let u: Vec<f64> = z.iter().map(|v| logistic(*v)).collect();
    let x = params
        .iter()
        .zip(&u)
        .map(|(p, u)| p.from_unit(*u))
        .collect();
    (u, x)
}

/// Log posterior in logit coordinates z (Jacobian included).
pub fn log_post_z(params: &[Parameter], em: &Emulator, z: &[f64]) -> f64 {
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

/// `n` starting points (logit coordinates) drawn from the prior, chain c from stream
/// (`seed`, `stream`, c).
fn prior_starts(params: &[Parameter], n: usize, seed: u64, stream: u64) -> Vec<Vec<f64>> {
    (0..n)
        .map(|c| {
            let mut rng = item_rng(seed, stream, c as u64);
            params
                .iter()
                .map(|p| {
                    logit(
                        p.to_unit(p.prior.quantile(open_unit(&mut rng))),
                        LOGIT_EPS_MCMC,
                    )
                })
                .collect()
        })
        .collect()
}

/// Adaptive Metropolis on the emulated posterior, `chains` chains from prior draws.
pub fn sample_posterior(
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

/// Squared Euclidean distance.
pub fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q).powi(2)).sum()
}
