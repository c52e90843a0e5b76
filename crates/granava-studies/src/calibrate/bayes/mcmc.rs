//! Markov chain Monte Carlo: adaptive random-walk Metropolis (Haario et al. 2001) on an
//! unbounded space, several chains in parallel. Its convergence diagnostics (R̂, bulk and tail
//! ESS) are `granava_core::diagnostics`, shared with the hazard ensembles that draw from a posterior.
//!
//! Adaptation only during burn-in: every 100 steps the proposal covariance becomes
//! (2.38²/d)·λ·(Σ + 10⁻⁸ I), Σ the covariance of the second half of the chain so far, and the
//! scale λ moves towards an acceptance rate of 0.15–0.35. The kept draws come from a fixed
//! proposal, so they are a valid Metropolis chain. Chain c draws from
//! `sampling::item_rng(seed, STREAM, c)`: results do not depend on the thread count.

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rayon::prelude::*;

use granava_core::sampling::{item_rng, normal_quantile, open_unit};

const STREAM: u64 = 0xB4E5_3C3C;

/// Settings of a run.
#[derive(Clone, Copy, Debug)]
pub struct McmcSettings {
    pub steps: usize,
    pub burn_in: usize,
    pub seed: u64,
    /// Initial proposal standard deviation, the same in every coordinate.
    pub init_scale: f64,
}

/// The kept draws of every chain.
#[derive(Clone, Debug)]
pub struct Chains {
    /// [chain][draw][coordinate].
    pub draws: Vec<Vec<Vec<f64>>>,
    /// Log target of every kept draw, [chain][draw].
    pub log_p: Vec<Vec<f64>>,
    /// Acceptance rate after burn-in, per chain.
    pub acceptance: Vec<f64>,
}

impl Chains {
    /// Coordinate `k` of every chain's draws.
    pub fn coordinate(&self, k: usize) -> Vec<Vec<f64>> {
        self.draws
            .iter()
            .map(|c| c.iter().map(|x| x[k]).collect())
            .collect()
    }
}

fn std_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    normal_quantile(open_unit(rng))
}

fn chain_cov(hist: &[Vec<f64>]) -> DMatrix<f64> {
    let d = hist[0].len();
    let n = hist.len() as f64;
    let mut m = vec![0.0; d];
    for x in hist {
        for k in 0..d {
            m[k] += x[k] / n;
        }
    }
    DMatrix::from_fn(d, d, |i, j| {
        hist.iter()
            .map(|x| (x[i] - m[i]) * (x[j] - m[j]))
            .sum::<f64>()
            / (n - 1.0).max(1.0)
    })
}

/// Runs one chain per start, in parallel.
pub fn adaptive_metropolis(
    log_p: &(dyn Fn(&[f64]) -> f64 + Sync),
    starts: &[Vec<f64>],
    s: &McmcSettings,
) -> Chains {
    let res: Vec<(Vec<Vec<f64>>, Vec<f64>, f64)> = starts
        .par_iter()
        .enumerate()
        .map(|(c, x0)| run_chain(log_p, x0, s, c as u64))
        .collect();
    let mut ch = Chains {
        draws: Vec::new(),
        log_p: Vec::new(),
        acceptance: Vec::new(),
    };
    for (d, l, a) in res {
        ch.draws.push(d);
        ch.log_p.push(l);
        ch.acceptance.push(a);
    }
    ch
}

fn run_chain(
    log_p: &(dyn Fn(&[f64]) -> f64 + Sync),
    x0: &[f64],
    s: &McmcSettings,
    chain: u64,
) -> (Vec<Vec<f64>>, Vec<f64>, f64) {
    let d = x0.len();
    let mut rng = item_rng(s.seed, STREAM, chain);
    let sd = 2.38 * 2.38 / d as f64;
    let mut lchol = DMatrix::<f64>::identity(d, d) * s.init_scale;
    let mut lambda = 1.0;
    let mut x = x0.to_vec();
    let mut lp = log_p(&x);
    let mut hist: Vec<Vec<f64>> = Vec::with_capacity(s.burn_in);
    let mut draws = Vec::with_capacity(s.steps.saturating_sub(s.burn_in));
    let mut lps = Vec::with_capacity(draws.capacity());
    let (mut acc_window, mut acc_kept) = (0usize, 0usize);
    for t in 0..s.steps {
        let z = DVector::from_iterator(d, (0..d).map(|_| std_normal(&mut rng)));
        let step = &lchol * z;
        let y: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
        let ly = log_p(&y);
        let u = open_unit(&mut rng);
        let accept = ly.is_finite() && (ly >= lp || u.ln() < ly - lp);
        if accept {
            x = y;
            lp = ly;
        }
        if t < s.burn_in {
            hist.push(x.clone());
            acc_window += accept as usize;
            if (t + 1) % 100 == 0 {
                let rate = acc_window as f64 / 100.0;
                acc_window = 0;
                if rate < 0.15 {
                    lambda *= 0.6;
                } else if rate > 0.35 {
                    lambda *= 1.5;
                }
                let half = &hist[hist.len() / 2..];
                let mut c = chain_cov(half) * (sd * lambda);
                for k in 0..d {
                    c[(k, k)] += 1e-8 * sd * lambda + 1e-12;
                }
                match c.cholesky() {
                    Some(ch) if half.len() > 2 * d + 10 => lchol = ch.l(),
                    _ => lchol = DMatrix::<f64>::identity(d, d) * (s.init_scale * lambda.sqrt()),
                }
            }
        } else {
            acc_kept += accept as usize;
            draws.push(x.clone());
            lps.push(lp);
        }
    }
    let kept = s.steps.saturating_sub(s.burn_in).max(1);
    (draws, lps, acc_kept as f64 / kept as f64)
}
