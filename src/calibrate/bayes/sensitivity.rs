//! Variance-based sensitivity: Sobol first-order and total indices by the pick-and-freeze
//! estimators of Saltelli et al. (2010) (first order) and Jansen (1999) (total), from two
//! base samples A, B of N points each (an Owen-scrambled Sobol design in 2d dimensions) and
//! the d matrices A_B^(i) (A with column i from B): N(d + 2) evaluations in all.
//!
//! ```text
//! V   = Var f over A ∪ B
//! S_i = (1/N) Σ_j f(B)_j (f(A_B^(i))_j − f(A)_j) / V
//! T_i = (1/2N) Σ_j (f(A)_j − f(A_B^(i))_j)² / V
//! ```

use rayon::prelude::*;

use crate::sampling::{Design, design_point};

/// Indices of one output.
#[derive(Clone, Debug)]
pub struct SobolIndices {
    pub first: Vec<f64>,
    pub total: Vec<f64>,
    /// Variance of the output over the input distribution.
    pub variance: f64,
}

/// Sobol indices of every output of `f` (which returns `outputs` values) with respect to
/// `dims` independent inputs; `f` receives points of the unit cube (map them through the
/// inputs' quantile functions inside it). `n` base points, seeded.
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
    (0..outputs)
        .map(|o| {
            let fa: Vec<f64> = vals[..n].iter().map(|v| v[o]).collect();
            let fb: Vec<f64> = vals[n..2 * n].iter().map(|v| v[o]).collect();
            let all: Vec<f64> = fa.iter().chain(&fb).copied().collect();
            let mean = all.iter().sum::<f64>() / all.len() as f64;
            let var = all.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / all.len() as f64;
            let (mut first, mut total) = (Vec::new(), Vec::new());
            for i in 0..dims {
                let fab: Vec<f64> = vals[(2 + i) * n..(3 + i) * n]
                    .iter()
                    .map(|v| v[o])
                    .collect();
                let vi = (0..n).map(|j| fb[j] * (fab[j] - fa[j])).sum::<f64>() / n as f64;
                let ti = (0..n).map(|j| (fa[j] - fab[j]).powi(2)).sum::<f64>() / (2.0 * n as f64);
                if var > 0.0 {
                    first.push(vi / var);
                    total.push(ti / var);
                } else {
                    first.push(0.0);
                    total.push(0.0);
                }
            }
            SobolIndices {
                first,
                total,
                variance: var,
            }
        })
        .collect()
}
