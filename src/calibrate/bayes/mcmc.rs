//! Markov chain Monte Carlo: adaptive random-walk Metropolis (Haario et al. 2001) on an
//! unbounded space, several chains in parallel, and the convergence diagnostics of
//! Vehtari et al. (2021): rank-normalised split-R̂ (the larger of bulk and folded) and the
//! effective sample size by Geyer's initial monotone sequence over split chains.
//!
//! Adaptation only during burn-in: every 100 steps the proposal covariance becomes
//! (2.38²/d)·λ·(Σ + 10⁻⁸ I), Σ the covariance of the second half of the chain so far, and the
//! scale λ moves towards an acceptance rate of 0.15–0.35. The kept draws come from a fixed
//! proposal, so they are a valid Metropolis chain. Chain c draws from
//! `sampling::item_rng(seed, STREAM, c)`: results do not depend on the thread count.

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rayon::prelude::*;

use crate::sampling::{item_rng, normal_quantile, open_unit};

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

// ------------------------------------------------------------------------------------------
// Diagnostics
// ------------------------------------------------------------------------------------------

/// Each chain cut into halves (the last draw of an odd chain dropped).
fn split(chains: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let mut out = Vec::new();
    for c in chains {
        let h = c.len() / 2;
        if h == 0 {
            continue;
        }
        out.push(c[..h].to_vec());
        out.push(c[h..2 * h].to_vec());
    }
    out
}

/// Classic R̂ (potential scale reduction) of equal-length chains.
fn rhat_of(chains: &[Vec<f64>]) -> f64 {
    let m = chains.len() as f64;
    let n = chains.iter().map(|c| c.len()).min().unwrap_or(0) as f64;
    if m < 2.0 || n < 2.0 {
        return f64::NAN;
    }
    let means: Vec<f64> = chains.iter().map(|c| c.iter().sum::<f64>() / n).collect();
    let gm = means.iter().sum::<f64>() / m;
    let b = n / (m - 1.0) * means.iter().map(|x| (x - gm).powi(2)).sum::<f64>();
    let w = chains
        .iter()
        .zip(&means)
        .map(|(c, mu)| c.iter().map(|x| (x - mu).powi(2)).sum::<f64>() / (n - 1.0))
        .sum::<f64>()
        / m;
    if w <= 0.0 {
        return if b <= 0.0 { 1.0 } else { f64::INFINITY };
    }
    let var_plus = (n - 1.0) / n * w + b / n;
    (var_plus / w).sqrt()
}

/// Classic split-R̂.
pub fn split_rhat(chains: &[Vec<f64>]) -> f64 {
    rhat_of(&split(chains))
}

/// Normal scores of the pooled ranks (average ranks for ties), chain by chain.
fn rank_normalize(chains: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let mut all: Vec<(f64, usize, usize)> = Vec::new();
    for (c, ch) in chains.iter().enumerate() {
        for (i, v) in ch.iter().enumerate() {
            all.push((*v, c, i));
        }
    }
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let s = all.len() as f64;
    let mut out: Vec<Vec<f64>> = chains.iter().map(|c| vec![0.0; c.len()]).collect();
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        let r = 0.5 * (i + j) as f64 + 1.0;
        let z = normal_quantile((r - 0.375) / (s + 0.25));
        for e in &all[i..=j] {
            out[e.1][e.2] = z;
        }
        i = j + 1;
    }
    out
}

/// Rank-normalised split-R̂ (Vehtari et al. 2021): the larger of the bulk R̂ and the R̂ of
/// the folded draws |x − median|.
pub fn rank_rhat(chains: &[Vec<f64>]) -> f64 {
    let sp = split(chains);
    let bulk = rhat_of(&rank_normalize(&sp));
    let mut pooled: Vec<f64> = sp.iter().flatten().copied().collect();
    pooled.sort_by(f64::total_cmp);
    let med = if pooled.is_empty() {
        0.0
    } else {
        pooled[pooled.len() / 2]
    };
    let folded: Vec<Vec<f64>> = sp
        .iter()
        .map(|c| c.iter().map(|x| (x - med).abs()).collect())
        .collect();
    let tail = rhat_of(&rank_normalize(&folded));
    bulk.max(tail)
}

/// Effective sample size over split chains (Geyer's initial monotone sequence on the
/// multi-chain autocorrelation of Stan's reference implementation).
pub fn ess(chains: &[Vec<f64>]) -> f64 {
    let sp = split(chains);
    let m = sp.len();
    let n = sp.iter().map(|c| c.len()).min().unwrap_or(0);
    if m == 0 || n < 4 {
        return f64::NAN;
    }
    let nf = n as f64;
    let means: Vec<f64> = sp.iter().map(|c| c[..n].iter().sum::<f64>() / nf).collect();
    let acov = |c: usize, t: usize| -> f64 {
        let x = &sp[c];
        let mu = means[c];
        (0..n - t)
            .map(|i| (x[i] - mu) * (x[i + t] - mu))
            .sum::<f64>()
            / nf
    };
    let acov0: Vec<f64> = (0..m).map(|c| acov(c, 0)).collect();
    let w = acov0.iter().map(|a| a * nf / (nf - 1.0)).sum::<f64>() / m as f64;
    let gm = means.iter().sum::<f64>() / m as f64;
    let b_over_n = if m > 1 {
        means.iter().map(|x| (x - gm).powi(2)).sum::<f64>() / (m as f64 - 1.0)
    } else {
        0.0
    };
    let var_plus = w * (nf - 1.0) / nf + b_over_n;
    if !(var_plus > 0.0) {
        return f64::NAN;
    }
    let rho = |t: usize| -> f64 {
        if t == 0 {
            return 1.0;
        }
        let mean_acov = (0..m).map(|c| acov(c, t)).sum::<f64>() / m as f64;
        1.0 - (w - mean_acov) / var_plus
    };
    let mut tau = -1.0;
    let mut prev = f64::INFINITY;
    let mut k = 0;
    while 2 * k + 1 < n {
        let p = rho(2 * k) + rho(2 * k + 1);
        if p < 0.0 {
            break;
        }
        let p = p.min(prev);
        tau += 2.0 * p;
        prev = p;
        k += 1;
    }
    let tau = tau.max(1.0 / (m as f64 * nf).log10().max(1.0));
    m as f64 * nf / tau
}
