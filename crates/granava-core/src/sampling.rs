//! Probability distributions of uncertain inputs and space-filling designs, shared by the
//! Bayesian calibration (priors) and the ensembles (input distributions).
//!
//! A distribution is written in TOML as a table tagged by `dist`:
//!
//! ```toml
//! { dist = "uniform", min = 0.1, max = 0.2 }
//! { dist = "normal", mean = 3.0, sd = 0.5 }
//! { dist = "truncnormal", mean = 3.0, sd = 0.5, min = 1.0, max = 6.0 }
//! { dist = "lognormal", mu = 6.9, sigma = 0.3 }      # ln x ~ N(mu, sigma²); median e^mu
//! { dist = "triangular", min = 0.5, mode = 1.0, max = 2.0 }
//! ```
//!
//! Every draw goes through the quantile function of a point u ∈ (0, 1), so that plain Monte
//! Carlo, Latin hypercube and scrambled Sobol designs share one mapping, and member `i` of a
//! design depends only on (seed, i) (and, for the Latin hypercube, on the number of members,
//! which fixes its strata).

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, Normal as StatNormal};

/// A univariate distribution (parameters in the units of the quantity it describes).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "dist", rename_all = "snake_case", deny_unknown_fields)]
pub enum Dist {
    Uniform {
        min: f64,
        max: f64,
    },
    Normal {
        mean: f64,
        sd: f64,
    },
    #[serde(rename = "truncnormal")]
    TruncNormal {
        mean: f64,
        sd: f64,
        min: f64,
        max: f64,
    },
    /// ln x ~ N(mu, sigma²).
    #[serde(rename = "lognormal")]
    LogNormal {
        mu: f64,
        sigma: f64,
    },
    Triangular {
        min: f64,
        mode: f64,
        max: f64,
    },
}

fn std_normal() -> StatNormal {
    // Infallible for (0, 1).
    StatNormal::new(0.0, 1.0).expect("standard normal")
}

/// Φ(z), the standard normal CDF.
pub fn normal_cdf(z: f64) -> f64 {
    std_normal().cdf(z)
}

/// Φ⁻¹(u), u ∈ (0, 1); u is kept 1e-300 away from 0 and 1.
pub fn normal_quantile(u: f64) -> f64 {
    std_normal().inverse_cdf(u.clamp(1e-300, 1.0 - 1e-16))
}

/// Parameters of a [`Dist`] that make no distribution; the message names the offending one
/// and says what is allowed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DistError {
    #[error("`{name}` must be a finite number, got {value}")]
    NotFinite { name: &'static str, value: f64 },
    #[error("`{name}` must be > 0, got {value}")]
    NotPositive { name: &'static str, value: f64 },
    #[error("`min` must be less than `max`, got min = {min}, max = {max}")]
    Unordered { min: f64, max: f64 },
    /// A truncated normal whose bounds hold (numerically) no probability.
    #[error(
        "[min, max] = [{min}, {max}] holds no probability of N({mean}, {sd}²): move the bounds towards the mean"
    )]
    NoMass {
        mean: f64,
        sd: f64,
        min: f64,
        max: f64,
    },
    #[error("`mode` = {mode} must lie within [min, max] = [{min}, {max}]")]
    ModeOutside { min: f64, mode: f64, max: f64 },
}

impl Dist {
    /// Checks the parameters; the error names the offending one and says what is allowed.
    pub fn validate(&self) -> Result<(), DistError> {
        let finite = |name: &'static str, value: f64| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(DistError::NotFinite { name, value })
            }
        };
        let positive = |name: &'static str, value: f64| {
            finite(name, value)?;
            if value > 0.0 {
                Ok(())
            } else {
                Err(DistError::NotPositive { name, value })
            }
        };
        let ordered = |min: f64, max: f64| {
            finite("min", min)?;
            finite("max", max)?;
            if min < max {
                Ok(())
            } else {
                Err(DistError::Unordered { min, max })
            }
        };
        match *self {
            Dist::Uniform { min, max } => ordered(min, max),
            Dist::Normal { mean, sd } => {
                finite("mean", mean)?;
                positive("sd", sd)
            }
            Dist::TruncNormal { mean, sd, min, max } => {
                finite("mean", mean)?;
                positive("sd", sd)?;
                ordered(min, max)?;
                let (a, b) = ((min - mean) / sd, (max - mean) / sd);
                if normal_cdf(b) - normal_cdf(a) < 1e-12 {
                    return Err(DistError::NoMass { mean, sd, min, max });
                }
                Ok(())
            }
            Dist::LogNormal { mu, sigma } => {
                finite("mu", mu)?;
                positive("sigma", sigma)
            }
            Dist::Triangular { min, mode, max } => {
                ordered(min, max)?;
                finite("mode", mode)?;
                if mode < min || mode > max {
                    return Err(DistError::ModeOutside { min, mode, max });
                }
                Ok(())
            }
        }
    }

    /// The quantile function (inverse CDF) at u ∈ (0, 1).
    pub fn quantile(&self, u: f64) -> f64 {
        let u = u.clamp(1e-16, 1.0 - 1e-16);
        match *self {
            Dist::Uniform { min, max } => min + (max - min) * u,
            Dist::Normal { mean, sd } => mean + sd * normal_quantile(u),
            Dist::TruncNormal { mean, sd, min, max } => {
                let (fa, fb) = (normal_cdf((min - mean) / sd), normal_cdf((max - mean) / sd));
                (mean + sd * normal_quantile(fa + u * (fb - fa))).clamp(min, max)
            }
            Dist::LogNormal { mu, sigma } => (mu + sigma * normal_quantile(u)).exp(),
            Dist::Triangular { min, mode, max } => {
                let fc = (mode - min) / (max - min);
                if u < fc {
                    min + (u * (max - min) * (mode - min)).sqrt()
                } else {
                    max - ((1.0 - u) * (max - min) * (max - mode)).sqrt()
                }
            }
        }
    }

    /// The CDF at x.
    pub fn cdf(&self, x: f64) -> f64 {
        match *self {
            Dist::Uniform { min, max } => ((x - min) / (max - min)).clamp(0.0, 1.0),
            Dist::Normal { mean, sd } => normal_cdf((x - mean) / sd),
            Dist::TruncNormal { mean, sd, min, max } => {
                let (fa, fb) = (normal_cdf((min - mean) / sd), normal_cdf((max - mean) / sd));
                ((normal_cdf((x.clamp(min, max) - mean) / sd) - fa) / (fb - fa)).clamp(0.0, 1.0)
            }
            Dist::LogNormal { mu, sigma } => {
                if x <= 0.0 {
                    0.0
                } else {
                    normal_cdf((x.ln() - mu) / sigma)
                }
            }
            Dist::Triangular { min, mode, max } => {
                if x <= min {
                    0.0
                } else if x >= max {
                    1.0
                } else if x <= mode {
                    (x - min).powi(2) / ((max - min) * (mode - min))
                } else {
                    1.0 - (max - x).powi(2) / ((max - min) * (max - mode))
                }
            }
        }
    }

    /// ln of the density at x; −∞ outside the support.
    pub fn ln_pdf(&self, x: f64) -> f64 {
        const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;
        let (lo, hi) = self.support();
        if !(x >= lo && x <= hi) {
            return f64::NEG_INFINITY;
        }
        match *self {
            Dist::Uniform { min, max } => -(max - min).ln(),
            Dist::Normal { mean, sd } => {
                let z = (x - mean) / sd;
                -0.5 * z * z - sd.ln() - LN_SQRT_2PI
            }
            Dist::TruncNormal { mean, sd, min, max } => {
                let z = (x - mean) / sd;
                let mass = normal_cdf((max - mean) / sd) - normal_cdf((min - mean) / sd);
                -0.5 * z * z - sd.ln() - LN_SQRT_2PI - mass.ln()
            }
            Dist::LogNormal { mu, sigma } => {
                if x <= 0.0 {
                    return f64::NEG_INFINITY;
                }
                let z = (x.ln() - mu) / sigma;
                -0.5 * z * z - sigma.ln() - LN_SQRT_2PI - x.ln()
            }
            Dist::Triangular { min, mode, max } => {
                let d = if x < mode {
                    2.0 * (x - min) / ((max - min) * (mode - min))
                } else if x > mode {
                    2.0 * (max - x) / ((max - min) * (max - mode))
                } else {
                    2.0 / (max - min)
                };
                d.ln()
            }
        }
    }

    /// The interval outside which the density is zero (infinite ends for unbounded laws).
    pub fn support(&self) -> (f64, f64) {
        match *self {
            Dist::Uniform { min, max }
            | Dist::TruncNormal { min, max, .. }
            | Dist::Triangular { min, max, .. } => (min, max),
            Dist::Normal { .. } => (f64::NEG_INFINITY, f64::INFINITY),
            Dist::LogNormal { .. } => (0.0, f64::INFINITY),
        }
    }

    /// The mean.
    pub fn mean(&self) -> f64 {
        match *self {
            Dist::Uniform { min, max } => 0.5 * (min + max),
            Dist::Normal { mean, .. } => mean,
            Dist::TruncNormal { mean, sd, min, max } => {
                let (a, b) = ((min - mean) / sd, (max - mean) / sd);
                let phi = |z: f64| (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
                mean + sd * (phi(a) - phi(b)) / (normal_cdf(b) - normal_cdf(a))
            }
            Dist::LogNormal { mu, sigma } => (mu + 0.5 * sigma * sigma).exp(),
            Dist::Triangular { min, mode, max } => (min + mode + max) / 3.0,
        }
    }

    /// The standard deviation (by quadrature of the quantile function for the truncated
    /// normal, in closed form otherwise).
    pub fn sd(&self) -> f64 {
        match *self {
            Dist::Uniform { min, max } => (max - min) / 12f64.sqrt(),
            Dist::Normal { sd, .. } => sd,
            Dist::LogNormal { mu, sigma } => {
                ((sigma * sigma).exp_m1() * (2.0 * mu + sigma * sigma).exp()).sqrt()
            }
            Dist::Triangular { min, mode, max } => {
                ((min * min + mode * mode + max * max - min * mode - min * max - mode * max) / 18.0)
                    .sqrt()
            }
            Dist::TruncNormal { .. } => {
                let n = 4000;
                let m = self.mean();
                let var = (0..n)
                    .map(|k| {
                        let x = self.quantile((k as f64 + 0.5) / n as f64);
                        (x - m) * (x - m)
                    })
                    .sum::<f64>()
                    / n as f64;
                var.sqrt()
            }
        }
    }

    /// One random draw.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        self.quantile(open_unit(rng))
    }
}

/// A uniform draw in the open interval (0, 1).
pub fn open_unit<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    loop {
        let u: f64 = rng.random();
        if u > 0.0 {
            return u;
        }
    }
}

/// SplitMix64: a bijective 64-bit mixer, used to derive independent seeds.
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The random stream of item `i` of a run seeded with `seed` (and a `stream` tag so that
/// different uses of the same seed do not share draws): independent of every other item,
/// of the thread that draws it and of the order in which items are drawn.
pub fn item_rng(seed: u64, stream: u64, i: u64) -> StdRng {
    StdRng::seed_from_u64(splitmix64(
        splitmix64(seed ^ splitmix64(stream)).wrapping_add(i),
    ))
}

/// How the points of a design fill the unit cube.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Design {
    /// Independent uniform points.
    MonteCarlo,
    /// Latin hypercube: in each dimension one point per stratum of width 1/n.
    #[default]
    LatinHypercube,
    /// Owen-scrambled Sobol sequence (sobol_burley): at most [`SOBOL_MAX_POINTS`] points in
    /// at most [`SOBOL_MAX_DIMS`] dimensions ([`check_sobol`]).
    Sobol,
}

/// Most dimensions a Sobol design takes (sobol_burley's `NUM_DIMENSIONS`; beyond it, it panics).
pub const SOBOL_MAX_DIMS: usize = 256;

/// Most points a Sobol design takes: sobol_burley supports sample indices below 2¹⁶ only
/// (in release builds it returns unspecified values beyond, without an error).
pub const SOBOL_MAX_POINTS: usize = 1 << 16;

/// A Sobol design larger than the generator supports.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DesignError {
    #[error(
        "a Sobol design takes at most {SOBOL_MAX_POINTS} points (2^16, the limit of its generator), got {points}"
    )]
    SobolPoints { points: usize },
    #[error("a Sobol design takes at most {SOBOL_MAX_DIMS} dimensions, got {dims}")]
    SobolDims { dims: usize },
}

/// Checks that an `points`-point Sobol design in `dims` dimensions is within the generator's
/// limits; callers check this where a file asks for the design, and name the key.
pub fn check_sobol(points: usize, dims: usize) -> Result<(), DesignError> {
    if points > SOBOL_MAX_POINTS {
        return Err(DesignError::SobolPoints { points });
    }
    if dims > SOBOL_MAX_DIMS {
        return Err(DesignError::SobolDims { dims });
    }
    Ok(())
}

/// Point `i` (0-based) of an `n`-point design in `dims` dimensions, in (0, 1)^dims; it
/// depends only on (design, seed, n, i). For Monte Carlo and Sobol `n` is not used.
///
/// Precondition for Sobol: `i < SOBOL_MAX_POINTS` and `dims <= SOBOL_MAX_DIMS` (the entry
/// points check the design with [`check_sobol`]); this panics rather than return the
/// generator's unspecified values beyond them.
pub fn design_point(design: Design, seed: u64, n: usize, i: usize, dims: usize) -> Vec<f64> {
    const STREAM_POINT: u64 = 1;
    const STREAM_PERM: u64 = 2;
    match design {
        Design::MonteCarlo => {
            let mut rng = item_rng(seed, STREAM_POINT, i as u64);
            (0..dims).map(|_| open_unit(&mut rng)).collect()
        }
        Design::LatinHypercube => {
            let mut rng = item_rng(seed, STREAM_POINT, i as u64);
            (0..dims)
                .map(|d| {
                    let stratum = permuted_index(
                        i as u64,
                        n as u64,
                        item_rng(seed, STREAM_PERM, d as u64).random(),
                    );
                    (stratum as f64 + open_unit(&mut rng)) / n as f64
                })
                .collect()
        }
        Design::Sobol => {
            // One comparison per point: cheap next to any use of it, and it turns silent
            // garbage (release builds of sobol_burley) into a loud bug.
            assert!(
                i < SOBOL_MAX_POINTS && dims <= SOBOL_MAX_DIMS,
                "Sobol point {i} in {dims} dimensions is beyond the generator (check_sobol)"
            );
            let s = (splitmix64(seed) & 0xFFFF_FFFF) as u32;
            (0..dims)
                .map(|d| {
                    let u = sobol_burley::sample(i as u32, d as u32, s) as f64;
                    // Keep u inside (0, 1): f32 points can be exactly 0.
                    u.clamp(0.5 / (1u64 << 32) as f64, 1.0 - 0.5 / (1u64 << 24) as f64)
                })
                .collect()
        }
    }
}

/// The image of `i` under a pseudo-random permutation of 0..n chosen by `key`: a keyed
/// bijection (cycle-walking over a 4-round Feistel network on the next power of two), so
/// each index is computed alone, without storing the permutation.
pub fn permuted_index(i: u64, n: u64, key: u64) -> u64 {
    assert!(i < n, "index {i} outside 0..{n}");
    let bits = (64 - (n.max(2) - 1).leading_zeros()).max(2);
    let half = bits.div_ceil(2);
    let mask_lo = (1u64 << half) - 1;
    let mut x = i;
    loop {
        let (mut l, mut r) = (x >> half, x & mask_lo);
        for round in 0..4u64 {
            let f = splitmix64(r ^ splitmix64(key.wrapping_add(round))) & mask_lo;
            (l, r) = (r, (l ^ f) & mask_lo);
        }
        x = (l << half) | r;
        if x < n {
            return x;
        }
    }
}
