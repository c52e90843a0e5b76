//! The Mann–Whitney U test of the hazard report (do failed members differ from the successful
//! ones in an input?), written out because it is a few lines; the per-cell interval of a
//! probability map is `diagnostics::wilson`. Pure functions; no I/O. Its normal tail is
//! `sampling::normal_cdf` (statrs), the one Φ of granava.

use granava_core::sampling::normal_cdf;

/// A Mann–Whitney U test of two samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MannWhitney {
    /// U of the first sample: pairs (a, b) with a > b, ties counting one half.
    pub u: f64,
    /// Two-sided p-value of "both samples come from one distribution".
    pub p: f64,
    /// The smallest two-sided p-value these sample sizes can give (2/C(m+n, m), exact test):
    /// a p-value above the test's level cannot be reached when this is above it.
    pub p_min: f64,
    /// Whether `p` is exact (no ties, m·n ≤ [`EXACT_MAX_MN`]) or the normal approximation
    /// with tie and continuity corrections.
    pub exact: bool,
    /// The first sample tends to be larger: U > m n / 2.
    pub a_larger: bool,
}

/// Largest m·n for which the exact null distribution of U is computed (O(m·(m·n)) work).
pub const EXACT_MAX_MN: usize = 40_000;

/// The Mann–Whitney U test of samples `a` and `b` (both non-empty; NaNs are not expected:
/// they sort last). Exact without ties for small samples (Harding 1983: the counts of U are
/// the coefficients of the Gaussian binomial ∏ᵢ (1 − q^{n+i})/(1 − q^i)), otherwise the
/// normal approximation with the tie-corrected variance. None when a sample is empty.
pub fn mann_whitney(a: &[f64], b: &[f64]) -> Option<MannWhitney> {
    let (m, n) = (a.len(), b.len());
    if m == 0 || n == 0 {
        return None;
    }
    // Midranks of the pooled sample; tie groups for the variance correction.
    let mut all: Vec<(f64, bool)> = a
        .iter()
        .map(|x| (*x, true))
        .chain(b.iter().map(|x| (*x, false)))
        .collect();
    all.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut rank_sum_a = 0.0;
    let mut tie_term = 0.0;
    let mut ties = false;
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0 == all[i].0 {
            j += 1;
        }
        let t = (j - i + 1) as f64;
        let mid = 0.5 * (i + j) as f64 + 1.0;
        rank_sum_a += mid * all[i..=j].iter().filter(|e| e.1).count() as f64;
        if t > 1.0 {
            ties = true;
            tie_term += t * t * t - t;
        }
        i = j + 1;
    }
    let (mf, nf) = (m as f64, n as f64);
    let u = rank_sum_a - mf * (mf + 1.0) / 2.0;
    let mean = mf * nf / 2.0;
    let counts = (m * n <= EXACT_MAX_MN).then(|| u_counts(m.min(n), m.max(n)));
    let p_min = match &counts {
        Some(c) => (2.0 * c[0] / c.iter().sum::<f64>()).min(1.0),
        None => 2.0 * normal_cdf(-mean / (mf * nf * (mf + nf + 1.0) / 12.0).sqrt()),
    };
    let (p, exact) = match counts {
        Some(c) if !ties => {
            // U is symmetric about m n / 2: P(U ≤ min(u, mn − u)), doubled.
            let lo = u.min(mf * nf - u).round() as usize;
            let total: f64 = c.iter().sum();
            let tail: f64 = c[..=lo].iter().sum();
            ((2.0 * tail / total).min(1.0), true)
        }
        _ => {
            let n_all = mf + nf;
            let var = mf * nf / 12.0 * ((n_all + 1.0) - tie_term / (n_all * (n_all - 1.0)));
            let p = if var > 0.0 {
                let zc = ((u - mean).abs() - 0.5).max(0.0) / var.sqrt();
                (2.0 * normal_cdf(-zc)).min(1.0)
            } else {
                1.0
            };
            (p, false)
        }
    };
    Some(MannWhitney {
        u,
        p,
        p_min,
        exact,
        a_larger: u > mean,
    })
}

/// Counts of U = 0..=m·n over the C(m+n, m) arrangements of samples of sizes m ≤ n without
/// ties, as f64 (relative precision is what the p-value needs). Truncated power series: the
/// multiplications by (1 − q^{n+i}) and divisions by (1 − q^i) act on the low coefficients only.
fn u_counts(m: usize, n: usize) -> Vec<f64> {
    let mn = m * n;
    let mut c = vec![0.0; mn + 1];
    c[0] = 1.0;
    for i in 1..=m {
        for u in (n + i..=mn).rev() {
            c[u] -= c[u - n - i];
        }
        for u in i..=mn {
            c[u] += c[u - i];
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use granava_core::sampling::item_rng;
    use rand::Rng;

    #[test]
    fn exact_mann_whitney_matches_enumeration() {
        // a entirely below b: U = 0, p = 2/C(7, 3) = 2/35.
        let t = mann_whitney(&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0, 7.0]).unwrap();
        assert!(t.exact && t.u == 0.0 && !t.a_larger);
        assert!((t.p - 2.0 / 35.0).abs() < 1e-12, "{}", t.p);
        assert!((t.p_min - 2.0 / 35.0).abs() < 1e-12);
        // A mixed arrangement, against brute-force enumeration of all C(7, 3) splits.
        let a = [1.0, 4.0, 6.0];
        let b = [2.0, 3.0, 7.0, 8.0];
        let t = mann_whitney(&a, &b).unwrap();
        assert_eq!(t.u, 4.0);
        let pooled = [1.0, 2.0, 3.0, 4.0, 6.0, 7.0, 8.0];
        let (mut le, mut total) = (0u32, 0u32);
        for s in 0u32..(1 << 7) {
            if s.count_ones() != 3 {
                continue;
            }
            let aa: Vec<f64> = (0..7)
                .filter(|k| s >> k & 1 == 1)
                .map(|k| pooled[k])
                .collect();
            let bb: Vec<f64> = (0..7)
                .filter(|k| s >> k & 1 == 0)
                .map(|k| pooled[k])
                .collect();
            let u: usize = aa.iter().map(|x| bb.iter().filter(|y| x > y).count()).sum();
            total += 1;
            le += (u.min(12 - u) <= 4) as u32;
        }
        assert_eq!(total, 35);
        assert!((t.p - le as f64 / 35.0).abs() < 1e-12, "{} vs {le}/35", t.p);
    }

    /// Failed members planted where an input is high are detected; failures at random are not
    /// (at the 1 % level, 40 of 200 members failing).
    #[test]
    fn mann_whitney_detects_a_planted_dependence_only() {
        let mut rng = item_rng(11, 0, 0);
        let x: Vec<f64> = (0..200).map(|_| rng.random::<f64>()).collect();
        // Planted: members with x > 0.8 fail (40 expected).
        let (fail, ok): (Vec<f64>, Vec<f64>) = x.iter().partition(|v| **v > 0.8);
        let t = mann_whitney(&fail, &ok).unwrap();
        assert!(t.p < 1e-10 && t.a_larger, "{t:?}");
        // Independent: each member fails with probability 0.2 by a separate stream. Under the
        // null p is uniform, so this fails 1 % of seeds; seeds are fixed, so it is deterministic.
        let mut r2 = item_rng(12, 0, 0);
        let flags: Vec<bool> = (0..200).map(|_| r2.random::<f64>() < 0.2).collect();
        let fail: Vec<f64> = x
            .iter()
            .zip(&flags)
            .filter(|p| *p.1)
            .map(|p| *p.0)
            .collect();
        let ok: Vec<f64> = x
            .iter()
            .zip(&flags)
            .filter(|p| !*p.1)
            .map(|p| *p.0)
            .collect();
        let t = mann_whitney(&fail, &ok).unwrap();
        assert!(t.p > 0.01, "{t:?}");
    }

    #[test]
    fn normal_approximation_with_ties() {
        // Many ties (posterior rows drawn twice): the approximation is used, and a shift is seen.
        // a: 5..=14, each three times; b: 0..=9, each six times.
        let a: Vec<f64> = (0..30).map(|k| (k / 3) as f64 + 5.0).collect();
        let b: Vec<f64> = (0..60).map(|k| (k / 6) as f64).collect();
        let t = mann_whitney(&a, &b).unwrap();
        assert!(!t.exact && t.a_larger && t.p < 1e-3, "{t:?}");
        // Identical samples: no evidence at all.
        let t = mann_whitney(&a, &a).unwrap();
        assert!(t.p > 0.9, "{t:?}");
        assert!(mann_whitney(&[], &a).is_none());
    }
}
