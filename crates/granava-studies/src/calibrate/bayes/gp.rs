//! A Gaussian-process emulator of one scalar output on the unit cube.
//!
//! Model: y(u) = μ + s·f(u), with μ, s the mean and standard deviation of the training data
//! (fixed standardisation), and f a zero-mean GP with covariance
//!
//! ```text
//! k(u, u') = σ_c² + σ_f² m52(r) + σ_n² δ(u, u'),   r² = Σ_d ((u_d − u'_d) / ℓ_d)²,
//! m52(r) = (1 + √5 r + 5r²/3) e^{−√5 r}
//! ```
//!
//! (Matérn-5/2 with automatic relevance determination; σ_c² = 1 is a constant mean with a
//! standard-normal prior, integrated out, so the closed-form leave-one-out formulas hold
//! exactly; σ_n² is a nugget for the simulator's own roughness, e.g. a runout that moves in
//! whole cells). The hyperparameters (ln ℓ_d, ln σ_f², ln σ_n²) maximise the log marginal
//! likelihood (multi-start Nelder–Mead from argmin, inside fixed bounds). Leave-one-out
//! predictions in closed form (Rasmussen & Williams 2006, eq. 5.12):
//! μ₋ᵢ = yᵢ − [K⁻¹y]ᵢ / [K⁻¹]ᵢᵢ, σ²₋ᵢ = 1 / [K⁻¹]ᵢᵢ.

use argmin::core::{CostFunction, Executor};
use argmin::solver::neldermead::NelderMead;
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

/// Prior variance of the constant mean (standardised units).
pub const MEAN_VAR: f64 = 1.0;

/// Bounds of the hyperparameters (natural logs): length scales on the unit cube, signal
/// variance and nugget in standardised units.
pub const LN_LEN: (f64, f64) = (-3.5, 3.0);
pub const LN_SF2: (f64, f64) = (-4.6, 4.6);
pub const LN_NUGGET: (f64, f64) = (-13.8, -0.7);
/// Added to the nugget on the training matrix's diagonal so that its Cholesky factor exists.
const NUGGET_JITTER: f64 = 1e-10;

/// The emulator cannot be fitted to its training data (the message says why).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct GpError(pub String);

/// Hyperparameters of the kernel (natural logs).
#[derive(Clone, Debug, PartialEq)]
pub struct Hyper {
    pub ln_len: Vec<f64>,
    pub ln_sf2: f64,
    pub ln_nugget: f64,
}

impl Hyper {
    fn to_vec(&self) -> Vec<f64> {
        let mut v = self.ln_len.clone();
        v.push(self.ln_sf2);
        v.push(self.ln_nugget);
        v
    }
    fn from_vec(v: &[f64]) -> Self {
        let d = v.len() - 2;
        Self {
            ln_len: v[..d].to_vec(),
            ln_sf2: v[d],
            ln_nugget: v[d + 1],
        }
    }
    fn clamped(&self) -> Self {
        Self {
            ln_len: self
                .ln_len
                .iter()
                .map(|l| l.clamp(LN_LEN.0, LN_LEN.1))
                .collect(),
            ln_sf2: self.ln_sf2.clamp(LN_SF2.0, LN_SF2.1),
            ln_nugget: self.ln_nugget.clamp(LN_NUGGET.0, LN_NUGGET.1),
        }
    }
    /// Squared distance outside the bounds (0 inside).
    fn excess(&self) -> f64 {
        let out = |v: f64, (lo, hi): (f64, f64)| {
            if v < lo {
                (lo - v).powi(2)
            } else if v > hi {
                (v - hi).powi(2)
            } else {
                0.0
            }
        };
        self.ln_len.iter().map(|l| out(*l, LN_LEN)).sum::<f64>()
            + out(self.ln_sf2, LN_SF2)
            + out(self.ln_nugget, LN_NUGGET)
    }
}

/// A fitted emulator.
#[derive(Clone, Debug)]
pub struct Gp {
    x: Vec<Vec<f64>>,
    y: Vec<f64>,
    pub y_mean: f64,
    pub y_scale: f64,
    pub hyper: Hyper,
    inv_len2: Vec<f64>,
    sf2: f64,
    l: DMatrix<f64>,
    alpha: DVector<f64>,
    /// Log marginal likelihood of the standardised data.
    pub lml: f64,
}

fn matern52(r2: f64) -> f64 {
    let r = (5.0 * r2).sqrt();
    (1.0 + r + r * r / 3.0) * (-r).exp()
}

fn cov(inv_len2: &[f64], sf2: f64, a: &[f64], b: &[f64]) -> f64 {
    let r2: f64 = a
        .iter()
        .zip(b)
        .zip(inv_len2)
        .map(|((p, q), w)| (p - q) * (p - q) * w)
        .sum();
    MEAN_VAR + sf2 * matern52(r2)
}

/// The training matrix with the nugget on the diagonal and its Cholesky factor.
fn factor(x: &[Vec<f64>], h: &Hyper) -> Option<(DMatrix<f64>, Vec<f64>, f64)> {
    let n = x.len();
    let inv_len2: Vec<f64> = h.ln_len.iter().map(|l| (-2.0 * l).exp()).collect();
    let sf2 = h.ln_sf2.exp();
    let nug = h.ln_nugget.exp() + NUGGET_JITTER;
    // Only the lower triangle: the Cholesky factorisation reads nothing else, and the
    // covariances are half the cost of a hyperparameter search's evaluation.
    let mut k = DMatrix::zeros(n, n);
    for j in 0..n {
        k[(j, j)] = cov(&inv_len2, sf2, &x[j], &x[j]) + nug;
        for i in j + 1..n {
            k[(i, j)] = cov(&inv_len2, sf2, &x[i], &x[j]);
        }
    }
    let c = k.cholesky()?;
    Some((c.l(), inv_len2, sf2))
}

fn lml_of(l: &DMatrix<f64>, y: &DVector<f64>) -> (f64, DVector<f64>) {
    let n = y.len();
    let a = l.solve_lower_triangular(y).unwrap_or_else(|| y.clone());
    let alpha = l.tr_solve_lower_triangular(&a).unwrap_or_else(|| a.clone());
    let logdet: f64 = (0..n).map(|i| l[(i, i)].ln()).sum();
    let lml = -0.5 * y.dot(&alpha) - logdet - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
    (lml, alpha)
}

struct Nlml<'a> {
    x: &'a [Vec<f64>],
    y: &'a DVector<f64>,
}

impl CostFunction for Nlml<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let h = Hyper::from_vec(p);
        let pen = 1e3 * h.excess();
        let hc = h.clamped();
        Ok(match factor(self.x, &hc) {
            Some((l, _, _)) => -lml_of(&l, self.y).0 + pen,
            None => 1e10 + pen,
        })
    }
}

/// Covariance factorisations one [`Gp::fit`] may make at most: three starts of a Nelder–Mead
/// search over `d + 2` hyperparameters, each up to `150 (d + 2)` iterations of at most
/// `d + 2` evaluations after the `d + 3` of its first simplex.
pub fn fit_factorisations_max(d: usize) -> usize {
    let k = d + 2;
    3 * (k + 1 + 150 * k * k)
}

/// Seconds one covariance factorisation of `n` training points in `d` dimensions takes on
/// this machine: one measured at `min(n, 800)` points, scaled by the n³ of the Cholesky.
pub fn factorisation_seconds(n: usize, d: usize) -> f64 {
    let m = n.clamp(2, 800);
    let x: Vec<Vec<f64>> = (0..m)
        .map(|i| {
            (0..d.max(1))
                .map(|k| ((i * (2 * k + 3) + k) % m) as f64 / m as f64)
                .collect()
        })
        .collect();
    let h = Hyper {
        ln_len: vec![0.3f64.ln(); d.max(1)],
        ln_sf2: 0.0,
        ln_nugget: -4.6,
    };
    let t = std::time::Instant::now();
    let _ = std::hint::black_box(factor(&x, &h));
    t.elapsed().as_secs_f64() * (n as f64 / m as f64).powi(3)
}

impl Gp {
    /// Fits the emulator: standardises `y`, chooses the hyperparameters by maximum marginal
    /// likelihood. `x` in the unit cube, one row per training point.
    pub fn fit(x: &[Vec<f64>], y: &[f64]) -> Result<Gp, GpError> {
        let n = x.len();
        if n < 2 {
            return Err(GpError(format!(
                "an emulator needs at least 2 training points, got {n}"
            )));
        }
        let d = x[0].len();
        let mean = y.iter().sum::<f64>() / n as f64;
        let var = y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let scale = if var.sqrt() > 1e-12 * (1.0 + mean.abs()) {
            var.sqrt()
        } else {
            1.0
        };
        let ys = DVector::from_iterator(n, y.iter().map(|v| (v - mean) / scale));
        // The three starts in parallel; the best is taken in start order, as if in sequence.
        let starts = [
            (0.3f64.ln(), -6.9),
            (1.0f64.ln(), -4.6),
            (0.1f64.ln(), -9.2),
        ];
        let found: Vec<Option<(f64, Hyper)>> = starts
            .par_iter()
            .map(|&(ln_l, ln_n)| {
                let h0 = Hyper {
                    ln_len: vec![ln_l; d],
                    ln_sf2: 0.0,
                    ln_nugget: ln_n,
                };
                let v0 = h0.to_vec();
                let mut simplex = vec![v0.clone()];
                for k in 0..v0.len() {
                    let mut v = v0.clone();
                    v[k] += if k < d { 0.7 } else { 1.5 };
                    simplex.push(v);
                }
                let cost = Nlml { x, y: &ys };
                let solver = NelderMead::new(simplex).with_sd_tolerance(1e-7).ok()?;
                let res = Executor::new(cost, solver)
                    .configure(|s| s.max_iters(150 * (d as u64 + 2)))
                    .run()
                    .ok()?;
                let st = res.state();
                let p = st.best_param.as_ref()?;
                Some((st.best_cost, Hyper::from_vec(p).clamped()))
            })
            .collect();
        let mut best: Option<(f64, Hyper)> = None;
        for (c, h) in found.into_iter().flatten() {
            if best.as_ref().is_none_or(|(b, _)| c < *b) {
                best = Some((c, h));
            }
        }
        let (_, h) =
            best.ok_or_else(|| GpError("the emulator's hyperparameter search failed".into()))?;
        Self::with_hyper(x, y, mean, scale, &h)
    }

    /// The emulator with fixed standardisation and hyperparameters.
    pub fn with_hyper(
        x: &[Vec<f64>],
        y: &[f64],
        y_mean: f64,
        y_scale: f64,
        h: &Hyper,
    ) -> Result<Gp, GpError> {
        let n = x.len();
        let ys = DVector::from_iterator(n, y.iter().map(|v| (v - y_mean) / y_scale));
        let (l, inv_len2, sf2) = factor(x, h).ok_or_else(|| {
            GpError("the emulator's covariance matrix is not positive definite".into())
        })?;
        let (lml, alpha) = lml_of(&l, &ys);
        Ok(Gp {
            x: x.to_vec(),
            y: y.to_vec(),
            y_mean,
            y_scale,
            hyper: h.clone(),
            inv_len2,
            sf2,
            l,
            alpha,
            lml,
        })
    }

    /// Training inputs and outputs.
    pub fn data(&self) -> (&[Vec<f64>], &[f64]) {
        (&self.x, &self.y)
    }

    fn kstar(&self, u: &[f64]) -> DVector<f64> {
        DVector::from_iterator(
            self.x.len(),
            self.x.iter().map(|xi| cov(&self.inv_len2, self.sf2, u, xi)),
        )
    }

    /// Predictive mean at `u`.
    pub fn mean(&self, u: &[f64]) -> f64 {
        self.y_mean + self.y_scale * self.kstar(u).dot(&self.alpha)
    }

    /// Predictive mean and variance of a new *simulation* at `u`: the latent variance plus the
    /// nugget σ_n². This is what the likelihood must carry (`Emulator::log_lik`): a re-run at
    /// `u` lands anywhere within the simulator's own roughness (a runout that moves in whole
    /// cells), however well the latent function is known.
    pub fn predict(&self, u: &[f64]) -> (f64, f64) {
        let (m, var) = self.predict_latent(u);
        (m, var + self.nugget())
    }

    /// Predictive mean and variance of the latent function (without the nugget) at `u`. Active
    /// learning ranks candidates by it: more simulations shrink the latent variance, never
    /// the nugget, so only the latent part says where a simulation teaches the emulator
    /// something.
    pub fn predict_latent(&self, u: &[f64]) -> (f64, f64) {
        let ks = self.kstar(u);
        let m = self.y_mean + self.y_scale * ks.dot(&self.alpha);
        let v = self.l.solve_lower_triangular(&ks).unwrap_or(ks);
        let var = (MEAN_VAR + self.sf2 - v.norm_squared()).max(0.0);
        (m, var * self.y_scale * self.y_scale)
    }

    /// The nugget σ_n² in the units of the output (squared), with the jitter the training
    /// matrix adds to its diagonal (see `factor`).
    pub fn nugget(&self) -> f64 {
        (self.hyper.ln_nugget.exp() + NUGGET_JITTER) * self.y_scale * self.y_scale
    }

    /// Leave-one-out predictive means and variances (of the noisy output) of every training
    /// point, in closed form.
    pub fn loo(&self) -> Vec<(f64, f64)> {
        let n = self.x.len();
        let id = DMatrix::<f64>::identity(n, n);
        let linv = self.l.solve_lower_triangular(&id).unwrap_or(id);
        let kinv = linv.transpose() * &linv;
        (0..n)
            .map(|i| {
                let kii = kinv[(i, i)];
                let ys = (self.y[i] - self.y_mean) / self.y_scale;
                let mu = ys - self.alpha[i] / kii;
                (
                    self.y_mean + self.y_scale * mu,
                    self.y_scale * self.y_scale / kii,
                )
            })
            .collect()
    }
}

/// Leave-one-out summary of an emulator, in the units of its output.
#[derive(Clone, Debug)]
pub struct LooSummary {
    /// Root mean square of yᵢ − μ₋ᵢ.
    pub rmse: f64,
    /// Standard deviation of the training outputs.
    pub data_sd: f64,
    /// rmse / data_sd.
    pub relative: f64,
    /// Root mean square of the standardised residuals (yᵢ − μ₋ᵢ)/σ₋ᵢ (≈ 1 when the stated
    /// uncertainty is right).
    pub standardized_rms: f64,
    /// Fraction of |standardised residual| ≤ 2.
    pub within_2sd: f64,
}

impl Gp {
    /// The leave-one-out summary.
    pub fn loo_summary(&self) -> LooSummary {
        let loo = self.loo();
        let n = loo.len() as f64;
        let mut se = 0.0;
        let mut zs = 0.0;
        let mut inside = 0usize;
        for ((m, v), y) in loo.iter().zip(&self.y) {
            se += (y - m).powi(2);
            let z = (y - m) / v.sqrt().max(1e-300);
            zs += z * z;
            if z.abs() <= 2.0 {
                inside += 1;
            }
        }
        let mean = self.y.iter().sum::<f64>() / n;
        let sd =
            (self.y.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
        let rmse = (se / n).sqrt();
        LooSummary {
            rmse,
            data_sd: sd,
            relative: if sd > 0.0 { rmse / sd } else { 0.0 },
            standardized_rms: (zs / n).sqrt(),
            within_2sd: inside as f64 / n,
        }
    }
}
