//! The statistics of a coverage study, pure functions: the rank of the truth among thinned
//! posterior draws, its posterior CDF value, the binomial band of a coverage, the Wilson
//! interval of an observed fraction and the χ² test of a rank histogram.

use statrs::distribution::{Binomial, ChiSquared, ContinuousCDF, DiscreteCDF};

/// `l` of the `n` draws, evenly spaced: draw ⌊(j + ½)·n / l⌋ for j = 0..l. The draws come
/// chain after chain, so neighbours in the thinned set lie n / l steps apart in one chain
/// (Talts et al. 2018 §4: thinning to about the effective sample size makes the ranks of an
/// autocorrelated chain uniform). All `n` when `n ≤ l`.
pub fn thin_indices(n: usize, l: usize) -> Vec<usize> {
    if n <= l {
        return (0..n).collect();
    }
    (0..l).map(|j| ((2 * j + 1) * n) / (2 * l)).collect()
}

/// The rank of `truth` among `draws`: how many are below it (0..=draws.len()).
pub fn rank(truth: f64, draws: &[f64]) -> usize {
    draws.iter().filter(|x| **x < truth).count()
}

/// The fraction of `draws` below `truth` (the posterior CDF at the truth).
pub fn pit(truth: f64, draws: &[f64]) -> f64 {
    if draws.is_empty() {
        return f64::NAN;
    }
    rank(truth, draws) as f64 / draws.len() as f64
}

/// Whether the central credible interval of `level` (e.g. 0.9: from the 5 % to the 95 %
/// quantile) holds the truth whose posterior CDF value is `pit`.
pub fn covered(pit: f64, level: f64) -> bool {
    (pit - 0.5).abs() <= level / 2.0
}

/// The counts k of a Binomial(n, p) between which a count falls with probability at least
/// `conf`, `conf`/2 cut off each side: [lo, hi] with P(X < lo) ≤ (1 − conf)/2 and
/// P(X > hi) ≤ (1 − conf)/2.
pub fn binomial_band(n: usize, p: f64, conf: f64) -> (usize, usize) {
    if n == 0 {
        return (0, 0);
    }
    let Ok(b) = Binomial::new(p.clamp(0.0, 1.0), n as u64) else {
        return (0, n);
    };
    let tail = (1.0 - conf) / 2.0;
    // lo: the largest k with P(X < k) = cdf(k − 1) ≤ tail.
    let mut lo = 0;
    while lo < n && b.cdf(lo as u64) <= tail {
        lo += 1;
    }
    // hi: the smallest k with P(X > k) = 1 − cdf(k) ≤ tail.
    let mut hi = n;
    while hi > 0 && 1.0 - b.cdf(hi as u64 - 1) <= tail {
        hi -= 1;
    }
    (lo, hi.max(lo))
}

/// What a coverage says about the posterior's widths.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Within the band.
    Calibrated,
    /// Below it: the intervals are too narrow.
    Overconfident,
    /// Above it: too wide.
    Underconfident,
}

impl Verdict {
    /// The count `k` of `n` against the band of confidence `conf` of the nominal `level`.
    pub fn of(k: usize, n: usize, level: f64, conf: f64) -> Verdict {
        let (lo, hi) = binomial_band(n, level, conf);
        if k < lo {
            Verdict::Overconfident
        } else if k > hi {
            Verdict::Underconfident
        } else {
            Verdict::Calibrated
        }
    }
    pub fn text(self) -> &'static str {
        match self {
            Verdict::Calibrated => "consistent with calibrated",
            Verdict::Overconfident => "overconfident",
            Verdict::Underconfident => "underconfident",
        }
    }
}

/// Counts of `ranks` (each in 0..=l) in `bins` equal bins of the l + 1 possible ranks.
pub fn histogram(ranks: &[(usize, usize)], bins: usize) -> Vec<usize> {
    let mut h = vec![0; bins];
    for &(r, l) in ranks {
        // Rank r of l draws takes one of l + 1 values; its bin is ⌊r · bins / (l + 1)⌋.
        let b = (r * bins) / (l + 1);
        h[b.min(bins - 1)] += 1;
    }
    h
}

/// Pearson's χ² statistic of `counts` against equal expected counts, and its p-value with
/// bins − 1 degrees of freedom.
pub fn chi2_uniform(counts: &[usize]) -> (f64, f64) {
    let n: usize = counts.iter().sum();
    let b = counts.len();
    if n == 0 || b < 2 {
        return (f64::NAN, f64::NAN);
    }
    let e = n as f64 / b as f64;
    let x2: f64 = counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
    let p = ChiSquared::new((b - 1) as f64).map_or(f64::NAN, |d| 1.0 - d.cdf(x2));
    (x2, p)
}

/// The number of histogram bins for `n` replicates and ranks over `l` draws: the largest
/// divisor of l + 1 (so every bin holds as many possible ranks) not above `max` that leaves
/// at least 5 expected counts per bin (χ²'s rule of thumb), at least 2.
pub fn auto_bins(n: usize, l: usize, max: usize) -> usize {
    let cap = (n / 5).min(max).max(2);
    (2..=cap)
        .rev()
        .find(|b| (l + 1).is_multiple_of(*b))
        .unwrap_or(2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_holds_the_expected_count_and_is_symmetric_at_one_half() {
        let (lo, hi) = binomial_band(20, 0.5, 0.95);
        assert!(lo <= 10 && hi >= 10);
        assert_eq!(lo + hi, 20);
        // P(X ≤ 5) = 0.0207 ≤ 0.025 < P(X ≤ 6) = 0.0577 for Binomial(20, ½).
        assert_eq!((lo, hi), (6, 14));
    }

    #[test]
    fn thinning_spreads_over_all_draws() {
        let t = thin_indices(1000, 10);
        assert_eq!(t.len(), 10);
        assert_eq!(t[0], 50);
        assert_eq!(t[9], 950);
        assert_eq!(thin_indices(5, 10), vec![0, 1, 2, 3, 4]);
    }

    #[test]
    fn uniform_counts_pass_the_chi2_test() {
        let (x2, p) = chi2_uniform(&[5, 5, 5, 5]);
        assert_eq!(x2, 0.0);
        assert!((p - 1.0).abs() < 1e-12);
        let (_, p) = chi2_uniform(&[20, 0, 0, 0]);
        assert!(p < 1e-6);
    }

    #[test]
    fn bins_divide_the_ranks() {
        assert_eq!(auto_bins(20, 99, 20), 4);
        assert_eq!(auto_bins(100, 99, 10), 10);
        assert_eq!(
            histogram(&[(0, 99), (99, 99), (50, 99)], 4),
            vec![1, 0, 1, 1]
        );
    }
}
