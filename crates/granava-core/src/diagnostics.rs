//! Convergence diagnostics of Markov chains (Vehtari et al. 2021, "Rank-normalization,
//! folding, and localization: an improved R̂"): classic and rank-normalised split-R̂, the
//! effective sample size (ESS) of the draws, the bulk ESS (of the rank-normalised draws: what
//! a posterior median or sd is worth) and the tail ESS (the smaller ESS of the indicators of
//! the 5 % and 95 % quantiles: what a 90 % interval is worth). Pure functions of the draws,
//! `[chain][draw]`; shared by `calibrate` (its report) and `hazard` (the effective number of
//! members drawn from a posterior); and the Wilson score interval of a proportion estimated from
//! counts (a hazard map's per-cell probability, a coverage study's coverage).

use crate::sampling::normal_quantile;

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

/// Effective sample size over split chains of the draws as they are (Geyer's initial monotone
/// sequence on the multi-chain autocorrelation of Stan's reference implementation).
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

/// Bulk ESS: the ESS of the rank-normalised split chains.
pub fn ess_bulk(chains: &[Vec<f64>]) -> f64 {
    ess(&rank_normalize(chains))
}

/// Tail ESS: the smaller ESS of the indicators I(x ≤ q₀.₀₅) and I(x ≤ q₀.₉₅), q the pooled
/// quantiles; what the ends of a 90 % interval are worth.
pub fn ess_tail(chains: &[Vec<f64>]) -> f64 {
    let mut pooled: Vec<f64> = chains.iter().flatten().copied().collect();
    if pooled.is_empty() {
        return f64::NAN;
    }
    pooled.sort_by(f64::total_cmp);
    let q =
        |p: f64| pooled[((p * (pooled.len() - 1) as f64).round() as usize).min(pooled.len() - 1)];
    [q(0.05), q(0.95)]
        .into_iter()
        .map(|qv| {
            let ind: Vec<Vec<f64>> = chains
                .iter()
                .map(|c| c.iter().map(|x| if *x <= qv { 1.0 } else { 0.0 }).collect())
                .collect();
            ess(&ind)
        })
        .reduce(f64::min)
        .filter(|e| e.is_finite())
        .unwrap_or(f64::NAN)
}

/// The two-sided standard normal quantile of a confidence level: z with P(|Z| ≤ z) = level.
pub fn z_of_level(level: f64) -> f64 {
    normal_quantile(0.5 + 0.5 * level)
}

/// Wilson score interval of a proportion p̂ observed over `n` trials (n may be an effective,
/// non-integer count), at the two-sided normal quantile `z`:
/// (p̂ + z²/2n ± z √(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n). Unlike p̂ ± z√(p̂(1−p̂)/n) it has a
/// nonzero width at p̂ = 0 and p̂ = 1 (at p̂ = 0 the upper end is z²/(n + z²)) and stays in
/// [0, 1]. `n` ≤ 0 gives the uninformative [0, 1].
pub fn wilson(p: f64, n: f64, z: f64) -> (f64, f64) {
    if !(n > 0.0) {
        return (0.0, 1.0);
    }
    let z2 = z * z;
    let d = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / d;
    let half = z / d * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).max(0.0).sqrt();
    // At p̂ = 0 (1) the lower (upper) end is 0 (1) exactly; clamp the rounding.
    (
        (centre - half).clamp(0.0, 1.0),
        (centre + half).clamp(0.0, 1.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// `m` chains of `n` draws of an AR(1) process x_t = ρ x_{t−1} + e_t, optionally pushed
    /// through `f`: its ESS is n m (1 − ρ)/(1 + ρ) for the mean of x.
    fn ar1(m: usize, n: usize, rho: f64, f: fn(f64) -> f64) -> Vec<Vec<f64>> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        (0..m)
            .map(|_| {
                let mut x = 0.0;
                (0..n)
                    .map(|_| {
                        let e = normal_quantile(rng.random_range(1e-12..1.0 - 1e-12));
                        x = rho * x + (1.0 - rho * rho).sqrt() * e;
                        f(x)
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn bulk_and_tail_ess_follow_the_autocorrelation() {
        let (m, n, rho) = (4, 4000, 0.8);
        let expect = (m * n) as f64 * (1.0 - rho) / (1.0 + rho);
        let c = ar1(m, n, rho, |x| x);
        // The ESS estimator's sampling error at ~1,800 is about ±15 %.
        for (what, e) in [("ess", ess(&c)), ("bulk", ess_bulk(&c))] {
            assert!(
                (e / expect - 1.0).abs() < 0.25,
                "{what} {e} against {expect}"
            );
        }
        // A monotone transform leaves the bulk ESS unchanged (it sees ranks only) but not the
        // plain one: exp(3x) is far less autocorrelated than x (ρ_f(t) = (e^{9ρᵗ} − 1)/(e⁹ − 1)).
        let ce = ar1(m, n, rho, |x| (3.0 * x).exp());
        assert_eq!(ess_bulk(&ce), ess_bulk(&c));
        assert!(ess(&ce) > 1.5 * ess(&c), "{} {}", ess(&ce), ess(&c));
        // Tail indicators of an AR(1) are less correlated than the process, but positive:
        // the tail ESS is between the bulk ESS/2 and the number of draws.
        let t = ess_tail(&c);
        assert!(t > 0.5 * expect && t < (m * n) as f64, "tail {t}");
        // Independent draws: every ESS near the number of draws.
        let iid = ar1(m, n, 0.0, |x| x);
        for e in [ess_bulk(&iid), ess_tail(&iid)] {
            assert!((e / (m * n) as f64 - 1.0).abs() < 0.2, "iid {e}");
        }
    }

    // Reference values computed independently (python3, statistics.NormalDist and the closed
    // form): n = 10, k = 0: [0, 0.277533]; k = 5: [0.236593, 0.763407]; n = 100, k = 50:
    // [0.403832, 0.596168]; n = 10, k = 1: [0.017876, 0.404150].
    #[test]
    fn wilson_matches_reference_values() {
        let z = z_of_level(0.95);
        assert!((z - 1.959_964).abs() < 1e-6, "{z}");
        for (k, n, lo, hi) in [
            (0.0, 10.0, 0.0, 0.277_533),
            (5.0, 10.0, 0.236_593, 0.763_407),
            (50.0, 100.0, 0.403_832, 0.596_168),
            (1.0, 10.0, 0.017_876, 0.404_150),
            (10.0, 10.0, 0.722_467, 1.0),
        ] {
            let (l, h) = wilson(k / n, n, z);
            assert!(
                (l - lo).abs() < 1e-6 && (h - hi).abs() < 1e-6,
                "k={k} n={n}: [{l}, {h}]"
            );
        }
        // p̂ = 0: the upper end is z²/(n + z²), nonzero; fewer trials, a wider interval.
        let (_, h10) = wilson(0.0, 10.0, z);
        assert!((h10 - z * z / (10.0 + z * z)).abs() < 1e-12);
        assert!(wilson(0.0, 5.0, z).1 > h10);
        assert_eq!(wilson(0.3, 0.0, z), (0.0, 1.0));
    }

    #[test]
    fn tail_ess_of_constant_chains_is_nan() {
        assert!(ess_tail(&[vec![1.0; 100], vec![1.0; 100]]).is_nan());
        assert!(ess_tail(&[]).is_nan());
    }
}
