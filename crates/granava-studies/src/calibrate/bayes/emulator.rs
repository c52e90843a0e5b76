//! The emulated posterior: one GP ([`super::gp`]) per likelihood term, the emulated
//! log-likelihood (with the emulator's predictive variance, nugget included, under `inflate`,
//! and the model discrepancy integrated out), and the log posterior in the logit coordinates
//! the MCMC walks in.

use rayon::prelude::*;

use super::gp::Gp;
use super::likelihood::{Term, term_log_lik};
use super::mcmc::{self, Chains, McmcSettings};
use crate::calibrate::CalibError;
use crate::calibrate::problem::Evaluation;
use crate::calibrate::problem::{LOGIT_EPS_MCMC, Parameter, logistic, logit};
use granava_core::sampling::{item_rng, open_unit};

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

    /// Emulated log-likelihood at unit-cube point `u` (the MCMC's target) and two predictive
    /// variances of it. With `inflate`, each term's likelihood has the GP's predictive
    /// variance *of a simulation* (latent + nugget, [`Gp::predict`]) added to σ_k² (and the
    /// discrepancy δ_k integrated out, [`term_log_lik`]): the simulator's own roughness is then
    /// carried into the posterior instead of being trusted away.
    pub fn log_lik(&self, u: &[f64]) -> EmulatedLogLik {
        let mut out = EmulatedLogLik {
            ll: 0.0,
            var_latent: 0.0,
            var_sim: 0.0,
        };
        for (t, g) in self.terms.iter().zip(&self.gps) {
            let (m, s2_lat) = g.predict_latent(u);
            let s2 = s2_lat + g.nugget();
            let (r, dr) = t.residual(m);
            let (l, d1, d2) = term_log_lik(t, r, if self.inflate { s2 } else { 0.0 });
            out.ll += l;
            // Delta method to second order: Var ℓ(m + e) ≈ ℓ'² v + ½ ℓ''² v², e ~ N(0, v).
            let var = |v: f64| (d1 * dr).powi(2) * v + 0.5 * (d2 * dr * dr).powi(2) * v * v;
            out.var_latent += var(s2_lat);
            out.var_sim += var(s2);
        }
        out
    }

    /// Emulated log-likelihood from the GP means only (no emulator variance; the discrepancy
    /// term as in the target).
    pub fn log_lik_mean(&self, u: &[f64]) -> f64 {
        self.terms
            .iter()
            .zip(&self.gps)
            .map(|(t, g)| term_log_lik(t, t.residual(g.mean(u)).0, 0.0).0)
            .sum()
    }
}

/// The emulated log-likelihood at a point, and its predictive variances.
#[derive(Clone, Copy, Debug)]
pub struct EmulatedLogLik {
    /// The MCMC's log-likelihood.
    pub ll: f64,
    /// Variance of log L from the latent GP variance alone: what more simulations can reduce,
    /// hence active learning's criterion.
    pub var_latent: f64,
    /// Variance of log L of a simulation at the point (latent + nugget): what a re-run's
    /// simulated log L is compared against.
    pub var_sim: f64,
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
    let ll = em.log_lik(&u).ll;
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
