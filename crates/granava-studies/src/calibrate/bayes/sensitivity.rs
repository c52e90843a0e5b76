//! Variance-based sensitivity: Sobol first-order and total indices by the pick-and-freeze
//! estimators of Saltelli et al. (2010) (first order) and Jansen (1999) (total), from two
//! base samples A, B of N points each (an Owen-scrambled Sobol design in 2d dimensions) and
//! the d matrices A_B^(i) (A with column i from B): N(d + 2) evaluations in all.
//!
//! ```text
//! V   = Var f over A ∪ B
//! S_i = (1/N) Σ_j (f(B)_j − f̄) (f(A_B^(i))_j − f(A)_j) / V    (f̄ the mean over A ∪ B)
//! T_i = (1/2N) Σ_j (f(A)_j − f(A_B^(i))_j)² / V
//! ```
//!
//! Confidence intervals by the bootstrap over the base rows (Archer, Saltelli & Sobol 1997):
//! each replicate draws N row indices j with replacement and recomputes V, S_i, T_i from the
//! rows (f(A)_j, f(B)_j, f(A_B^(i))_j) already evaluated — no new evaluations. The interval is
//! the replicates' central [`CI_LEVEL`] percentile range. The bootstrap treats the rows as
//! independent; the scrambled-Sobol rows are more even than that, so the intervals are, if
//! anything, wider than the estimators' true spread.

use rand::Rng;
use rayon::prelude::*;

use granava_core::sampling::{Design, design_point, item_rng};

/// Bootstrap replicates per interval: enough for the 2.5 % and 97.5 % percentiles to settle
/// within ~10 % of the interval's width.
pub const BOOTSTRAP_REPLICATES: usize = 200;

/// Coverage of the intervals.
pub const CI_LEVEL: f64 = 0.95;

/// The bootstrap's random stream (`item_rng(seed, STREAM_BOOTSTRAP, replicate)`).
const STREAM_BOOTSTRAP: u64 = 0xB007;

/// Indices of one output, with their bootstrap intervals `(low, high)` at [`CI_LEVEL`].
#[derive(Clone, Debug)]
pub struct SobolIndices {
    pub first: Vec<f64>,
    pub total: Vec<f64>,
    pub first_ci: Vec<(f64, f64)>,
    pub total_ci: Vec<(f64, f64)>,
    /// Variance of the output over the input distribution.
    pub variance: f64,
    /// Base rows N (the model was evaluated N(d + 2) times).
    pub samples: usize,
}

/// One output's values on the rows: f(A), f(B), and f(A_B^(i)) per input i.
struct Rows {
    fa: Vec<f64>,
    fb: Vec<f64>,
    fab: Vec<Vec<f64>>,
}

impl Rows {
    /// (V, S_i per input, T_i per input) over the base rows `rows` (repeats allowed).
    fn estimate(&self, rows: &[usize]) -> (f64, Vec<f64>, Vec<f64>) {
        let n = rows.len() as f64;
        let mean = rows.iter().map(|&j| self.fa[j] + self.fb[j]).sum::<f64>() / (2.0 * n);
        let var = rows
            .iter()
            .map(|&j| (self.fa[j] - mean).powi(2) + (self.fb[j] - mean).powi(2))
            .sum::<f64>()
            / (2.0 * n);
        let (mut first, mut total) = (Vec::new(), Vec::new());
        for fab in &self.fab {
            // f(B) centred: the estimator's expectation does not change, but without it its
            // variance grows with mean² (ln V ≈ 12 moving by 0.01 gave S1 intervals of ±5).
            let vi = rows
                .iter()
                .map(|&j| (self.fb[j] - mean) * (fab[j] - self.fa[j]))
                .sum::<f64>()
                / n;
            let ti = rows
                .iter()
                .map(|&j| (self.fa[j] - fab[j]).powi(2))
                .sum::<f64>()
                / (2.0 * n);
            // A constant output moves with no input: every index 0.
            let (s, t) = if var > 0.0 {
                (vi / var, ti / var)
            } else {
                (0.0, 0.0)
            };
            first.push(s);
            total.push(t);
        }
        (var, first, total)
    }
}

/// Sobol indices of every output of `f` (which returns `outputs` values) with respect to
/// `dims` independent inputs; `f` receives points of the unit cube (map them through the
/// inputs' quantile functions inside it). `n` base points, seeded; the intervals come from
/// the same evaluations.
///
/// Precondition: `n` ≤ `SOBOL_MAX_POINTS` and `2 dims` ≤ `SOBOL_MAX_DIMS` (the base samples are
/// one Sobol design; `BayesCfg::validate` checks `bayes.sobol_samples` at load).
pub fn sobol_indices(
    f: &(dyn Fn(&[f64]) -> Vec<f64> + Sync),
    dims: usize,
    outputs: usize,
    n: usize,
    seed: u64,
) -> Vec<SobolIndices> {
    let base: Vec<Vec<f64>> = (0..n)
        .map(|j| design_point(Design::Sobol, seed, n, j, 2 * dims))
        .collect();
    // Rows: A, B, then A_B^(i) for each i; each row a point.
    let mut pts: Vec<Vec<f64>> = Vec::with_capacity(n * (dims + 2));
    pts.extend(base.iter().map(|p| p[..dims].to_vec()));
    pts.extend(base.iter().map(|p| p[dims..].to_vec()));
    for i in 0..dims {
        pts.extend(base.iter().map(|p| {
            let mut a = p[..dims].to_vec();
            a[i] = p[dims + i];
            a
        }));
    }
    let vals: Vec<Vec<f64>> = pts.par_iter().map(|u| f(u)).collect();
    let column = |block: usize, o: usize| -> Vec<f64> {
        vals[block * n..(block + 1) * n]
            .iter()
            .map(|v| v[o])
            .collect()
    };
    let rows: Vec<Rows> = (0..outputs)
        .map(|o| Rows {
            fa: column(0, o),
            fb: column(1, o),
            fab: (0..dims).map(|i| column(2 + i, o)).collect(),
        })
        .collect();
    let all: Vec<usize> = (0..n).collect();
    // Per replicate, per output: (S, T); each replicate from its own seeded stream, so the
    // intervals do not depend on the thread count.
    let reps: Vec<Vec<(Vec<f64>, Vec<f64>)>> = (0..BOOTSTRAP_REPLICATES)
        .into_par_iter()
        .map(|r| {
            let mut rng = item_rng(seed, STREAM_BOOTSTRAP, r as u64);
            let idx: Vec<usize> = (0..n).map(|_| rng.random_range(0..n)).collect();
            rows.iter()
                .map(|ro| {
                    let (_, s, t) = ro.estimate(&idx);
                    (s, t)
                })
                .collect()
        })
        .collect();
    rows.iter()
        .enumerate()
        .map(|(o, ro)| {
            let (variance, first, total) = ro.estimate(&all);
            // `of_total`: the replicates' T (else S).
            let ci = |of_total: bool| -> Vec<(f64, f64)> {
                (0..dims)
                    .map(|i| {
                        let v = reps.iter().map(|r| {
                            let (s, t) = &r[o];
                            if of_total { t[i] } else { s[i] }
                        });
                        percentile_interval(v.collect())
                    })
                    .collect()
            };
            SobolIndices {
                first_ci: ci(false),
                total_ci: ci(true),
                first,
                total,
                variance,
                samples: n,
            }
        })
        .collect()
}

/// The central [`CI_LEVEL`] range of the replicates `v` (linear interpolation between order
/// statistics).
fn percentile_interval(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| {
        let x = p * (v.len() - 1) as f64;
        let (lo, hi) = (x.floor() as usize, x.ceil() as usize);
        v[lo] + (v[hi] - v[lo]) * (x - lo as f64)
    };
    let tail = 0.5 * (1.0 - CI_LEVEL);
    (q(tail), q(1.0 - tail))
}
