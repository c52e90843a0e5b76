//! The likelihood of the Bayesian calibration: one residual term per observed quantity of the
//! site (see the noise model in [`crate::calibrate::bayes`]), Gaussian with the stated σ_k and,
//! unless turned off, a model-discrepancy sd δ_k ~ half-normal(τ_k) integrated out; and the log
//! prior.

use std::sync::OnceLock;

use nalgebra::{DMatrix, SymmetricEigen};

use crate::calibrate::file::Discrepancy;
use crate::calibrate::problem::{Calibration, Evaluation, Parameter};
use crate::site::{TRUTH_FILE, TwinNoise, Volume};

/// What a term compares.
#[derive(Clone, Debug, PartialEq)]
pub enum TermKind {
    /// The soft-CSI deficit, own-outline soft CSI − soft CSI (see [`area_target`]), against
    /// `target`, the deficit the outline's positional uncertainty leaves a perfect simulation.
    Area { target: f64 },
    /// Simulated runout (m) against the observed one.
    Runout { obs_m: f64 },
    /// ln of the deposit volume against [lo, hi] (lo = hi for a value).
    Volume { lo: f64, hi: f64 },
    /// ln of the volume at the i-th `flow_volumes` time.
    FlowVolume { i: usize, obs: f64 },
    /// Front position along the thalweg (m) at the i-th `front_positions` time.
    Front { i: usize, obs_m: f64 },
    /// At the i-th `[[point]]`: its cell's peak speed (m/s) or arrival time (s; a run that
    /// never reaches the point gives no value).
    Point {
        i: usize,
        what: PointQuantity,
        obs: f64,
    },
}

/// What a point observation records.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PointQuantity {
    PeakSpeed,
    Arrival,
}

/// One residual term of the likelihood.
#[derive(Clone, Debug)]
pub struct Term {
    pub name: String,
    /// What the emulator of this term models.
    pub quantity: String,
    pub kind: TermKind,
    /// The stated sd of the observation (measurement and emulator-free noise), in the units of
    /// the quantity.
    pub sigma: f64,
    /// Scale τ of the half-normal prior of the model-discrepancy sd δ (units of the quantity);
    /// `None`: no discrepancy term (an exact twin).
    pub delta_scale: Option<f64>,
}

impl Term {
    /// The simulated quantity of an evaluation (None when failed or missing).
    pub fn quantity_of(&self, e: &Evaluation) -> Option<f64> {
        let r = e.report.as_ref()?;
        let v = match &self.kind {
            TermKind::Area { .. } => e.own_soft_csi? - r.soft_csi?,
            TermKind::Runout { .. } => r.sim_runout_m.unwrap_or(0.0),
            TermKind::Volume { .. } => r.sim_volume_m3.filter(|v| *v > 0.0)?.ln(),
            TermKind::FlowVolume { i, .. } => {
                let v = *e.flow_volumes_m3.get(*i)?;
                if v > 0.0 { v.ln() } else { return None }
            }
            TermKind::Front { i, .. } => *e.front_positions_m.get(*i)?,
            TermKind::Point { i, what, .. } => {
                let [speed, arrival] = *e.point_values.get(*i)?;
                match what {
                    PointQuantity::PeakSpeed => speed,
                    PointQuantity::Arrival => arrival,
                }
            }
        };
        v.is_finite().then_some(v)
    }
    /// The residual of a quantity value, and its derivative.
    pub fn residual(&self, y: f64) -> (f64, f64) {
        match &self.kind {
            TermKind::Area { target } => (y - target, 1.0),
            TermKind::Runout { obs_m } => (y - obs_m, 1.0),
            TermKind::Volume { lo, hi } => {
                if y < *lo {
                    (y - lo, 1.0)
                } else if y > *hi {
                    (y - hi, 1.0)
                } else {
                    (0.0, 0.0)
                }
            }
            TermKind::FlowVolume { obs, .. } => (y - obs, 1.0),
            TermKind::Front { obs_m, .. } => (y - obs_m, 1.0),
            TermKind::Point { obs, .. } => (y - obs, 1.0),
        }
    }
    /// The observed value (or range) in the units of the simulated quantity: where a
    /// simulation's residual is 0.
    pub fn observed_interval(&self) -> (f64, f64) {
        match &self.kind {
            TermKind::Area { target } => (*target, *target),
            TermKind::Runout { obs_m } => (*obs_m, *obs_m),
            TermKind::Volume { lo, hi } => (*lo, *hi),
            TermKind::FlowVolume { obs, .. } => (*obs, *obs),
            TermKind::Front { obs_m, .. } => (*obs_m, *obs_m),
            TermKind::Point { obs, .. } => (*obs, *obs),
        }
    }
    /// The observation, as the report states it.
    pub fn observed(&self) -> String {
        match &self.kind {
            TermKind::Area { target } => format!("outline (soft-CSI deficit → {target:.3})"),
            TermKind::Runout { obs_m } => format!("runout {obs_m:.1} m"),
            TermKind::Volume { lo, hi } if lo == hi => format!("{:.4e} m³", lo.exp()),
            TermKind::Volume { lo, hi } => format!("{:.3e}–{:.3e} m³", lo.exp(), hi.exp()),
            TermKind::FlowVolume { obs, .. } => format!("{:.4e} m³", obs.exp()),
            TermKind::Front { obs_m, .. } => format!("front at {obs_m:.1} m"),
            TermKind::Point {
                what: PointQuantity::PeakSpeed,
                obs,
                ..
            } => format!("peak speed {obs:.2} m/s"),
            TermKind::Point {
                what: PointQuantity::Arrival,
                obs,
                ..
            } => format!("arrival at {obs:.1} s"),
        }
    }
}

/// The likelihood's terms for a calibration's site: those `likelihood.terms` names, or all.
pub fn terms(cal: &Calibration) -> Vec<Term> {
    let mut t = site_terms(cal);
    if let Some(keep) = &cal.file.likelihood.terms {
        t.retain(|term| keep.contains(&term.name));
    }
    t
}

/// A stated σ within this factor of the twin's recorded noise is taken as the same.
pub const NOISE_RATIO_OK: f64 = 1.25;

/// One warning per likelihood term whose stated σ is not the noise the site's twin was made
/// with (`truth.toml`'s `[noise]`, [`TwinNoise`]): a σ larger than the noise gives posteriors
/// wider than the data warrant (coverage above nominal), a smaller one narrower (below). Empty
/// for a site that is not a twin. Points state their σ in the site itself and are not checked.
pub fn noise_warnings(cal: &Calibration, terms: &[Term]) -> Vec<String> {
    let Some(noise) = TwinNoise::beside(&cal.site.path) else {
        return Vec::new();
    };
    let lk = &cal.file.likelihood;
    let mut w = Vec::new();
    let mut check = |what: &str, key: &str, stated: f64, twin: f64, unit: &str, flag: &str| {
        let same = if twin > 0.0 {
            (stated / twin) <= NOISE_RATIO_OK && (twin / stated) <= NOISE_RATIO_OK
        } else {
            stated == 0.0
        };
        if same {
            return;
        }
        let effect = if stated > twin {
            "wider than the data warrant (coverage above nominal)"
        } else {
            "narrower than the data warrant (overconfident)"
        };
        let twin_text = if twin > 0.0 {
            format!("{} {unit}", granava_core::numfmt::shortest(twin))
        } else {
            "0 (exact)".into()
        };
        w.push(format!(
            "NOISE: the {what} states `likelihood.{key}` = {} {unit} but its twin was made with {twin_text} ({} `[noise]`): the posterior will be {effect}; state the twin's noise, or make the twin with {flag}",
            granava_core::numfmt::shortest(stated),
            cal.site.path.with_file_name(TRUTH_FILE).display(),
        ));
    };
    for t in terms {
        match t.kind {
            TermKind::Runout { .. } => check(
                "runout term",
                "runout_sigma_m",
                t.sigma,
                noise.runout_sigma_m,
                "m",
                &format!("`granava observe --runout-error-m {}`", t.sigma),
            ),
            TermKind::Volume { lo, hi } if lo == hi => check(
                "volume term",
                "volume_sigma",
                t.sigma,
                noise.volume_sigma,
                "(ln units)",
                &format!("`--volume-error {}`", t.sigma),
            ),
            TermKind::Front { .. } => check(
                &format!("{} term", t.name),
                "front_sigma_m",
                t.sigma,
                noise.front_sigma_m,
                "m",
                &format!("`--front-error-m {}`", t.sigma),
            ),
            TermKind::Area { .. } => check(
                "area term's outline",
                "outline_sd_m",
                lk.outline_sd_m,
                noise.outline_sd_m,
                "m",
                &format!(
                    "`--outline-jitter-m {}` (the sd of a jitter uniform over a disc is half its radius)",
                    2.0 * lk.outline_sd_m
                ),
            ),
            _ => {}
        }
    }
    w
}

/// Every term the site observes, whatever `likelihood.terms` keeps.
pub fn site_terms(cal: &Calibration) -> Vec<Term> {
    let lk = &cal.file.likelihood;
    let delta = |tau: f64| (lk.discrepancy == Discrepancy::Fixed).then_some(tau);
    let mut t = Vec::new();
    if cal.site.affected.is_some() {
        t.push(Term {
            name: "area".into(),
            quantity: "soft-CSI deficit (own outline − observed)".into(),
            kind: TermKind::Area {
                target: area_target(cal),
            },
            sigma: lk.area_sigma,
            delta_scale: delta(lk.area_discrepancy),
        });
    }
    if let Some(o) = cal.obs_runout_m {
        t.push(Term {
            name: "runout".into(),
            quantity: "runout along the thalweg (m)".into(),
            kind: TermKind::Runout { obs_m: o },
            sigma: lk.runout_sigma_m,
            delta_scale: delta(lk.runout_discrepancy_m),
        });
    }
    let volume = |lo: f64, hi: f64, sigma: f64| Term {
        name: "volume".into(),
        quantity: "ln deposit volume".into(),
        kind: TermKind::Volume { lo, hi },
        sigma,
        delta_scale: delta(lk.volume_discrepancy),
    };
    match cal.site.deposit_volume {
        Some(Volume::Value { value_m3, sigma_m3 }) if value_m3 > 0.0 => {
            let s = lk.volume_sigma.unwrap_or(if sigma_m3 > 0.0 {
                sigma_m3 / value_m3
            } else {
                0.05
            });
            t.push(volume(value_m3.ln(), value_m3.ln(), s));
        }
        Some(Volume::Range { min_m3, max_m3 }) if min_m3 > 0.0 => t.push(volume(
            min_m3.ln(),
            max_m3.ln(),
            lk.volume_sigma.unwrap_or(0.1),
        )),
        _ => {}
    }
    for (i, fv) in cal.site.flow_volumes.iter().enumerate() {
        if fv.volume_m3 > 0.0 {
            t.push(Term {
                name: format!("flow_volume_{:.0}s", fv.t_s),
                quantity: format!("ln volume at {} s", fv.t_s),
                kind: TermKind::FlowVolume {
                    i,
                    obs: fv.volume_m3.ln(),
                },
                sigma: lk.flow_volume_sigma,
                delta_scale: delta(lk.flow_volume_discrepancy),
            });
        }
    }
    // The site's loader has checked that the scene has a thalweg to measure them along.
    for (i, f) in cal.site.front_positions.iter().enumerate() {
        t.push(Term {
            name: format!("front_{:.0}s", f.t_s),
            quantity: format!("front position along the thalweg at {} s (m)", f.t_s),
            kind: TermKind::Front {
                i,
                obs_m: f.distance_m,
            },
            sigma: lk.front_sigma_m,
            delta_scale: delta(lk.front_discrepancy_m),
        });
    }
    // A point's σ is the site's: the noise of that record, stated where it is recorded.
    for (i, p) in cal.site.points.iter().enumerate() {
        for (what, v, name, quantity, tau) in [
            (
                PointQuantity::PeakSpeed,
                p.peak_speed_m_s,
                "speed",
                "peak speed (m/s)",
                lk.speed_discrepancy_m_s,
            ),
            (
                PointQuantity::Arrival,
                p.arrival_time_s,
                "arrival",
                "arrival time (s)",
                lk.arrival_discrepancy_s,
            ),
        ] {
            if let Some(v) = v {
                t.push(Term {
                    name: format!("{name}_{}", p.name),
                    quantity: format!("{quantity} at point {}", p.name),
                    kind: TermKind::Point {
                        i,
                        what,
                        obs: v.value,
                    },
                    sigma: v.sigma,
                    delta_scale: delta(tau),
                });
            }
        }
    }
    t
}

/// The soft-CSI deficit a simulation that matches the observed outline up to its positional
/// sd ε (`likelihood.outline_sd_m`) is expected to have: its edge lies a distance |d| off the
/// observed one, E|d| = ε √(2/π) for a Gaussian d, so the mismatch area is M = P E|d| (P the
/// outline's length: cell edges between inside and outside, × π/4 for a staircase of random
/// orientation), half of it outside the outline (FP) and half inside (FN):
/// CSI = (A − M/2)/(A + M/2) and the deficit 1 − CSI = M/(A + M/2). ε = 0 gives 0, which an
/// exact twin reaches at its truth.
pub fn area_target(cal: &Calibration) -> f64 {
    let eps = cal.file.likelihood.outline_sd_m;
    let (Some(obs), true) = (cal.obs_mask.as_deref(), eps > 0.0) else {
        return 0.0;
    };
    let g = &cal.site.geom;
    let dom = &cal.site.domain;
    let inside = |r: usize, c: usize| obs[r * g.ncols + c] && dom[r * g.ncols + c];
    let (mut cells, mut edges) = (0usize, 0usize);
    for r in 0..g.nrows {
        for c in 0..g.ncols {
            let me = inside(r, c);
            cells += me as usize;
            if c + 1 < g.ncols && me != inside(r, c + 1) {
                edges += 1;
            }
            if r + 1 < g.nrows && me != inside(r + 1, c) {
                edges += 1;
            }
        }
    }
    let area = cells as f64 * g.cell * g.cell;
    let perimeter = edges as f64 * g.cell * std::f64::consts::FRAC_PI_4;
    let mismatch = perimeter * eps * std::f64::consts::FRAC_2_PI.sqrt();
    if area <= 0.0 {
        return 0.0;
    }
    (mismatch / (area + 0.5 * mismatch)).min(1.0)
}

/// Nodes t_j > 0 and weights w_j (Σ w_j = 1) for E[f(δ)] with δ = τ t, t ~ half-normal(1), f a
/// smooth function of δ²: Gauss–Hermite (probabilists', [`QUAD_NODES`] nodes, Golub–Welsch)
/// folded onto t ≥ 0, exact for polynomials in t² of degree < [`QUAD_NODES`].
pub fn half_normal_quadrature() -> &'static [(f64, f64)] {
    static Q: OnceLock<Vec<(f64, f64)>> = OnceLock::new();
    Q.get_or_init(|| {
        let n = QUAD_NODES;
        let mut j = DMatrix::<f64>::zeros(n, n);
        for k in 1..n {
            let b = (k as f64).sqrt();
            j[(k, k - 1)] = b;
            j[(k - 1, k)] = b;
        }
        let e = SymmetricEigen::new(j);
        let mut q: Vec<(f64, f64)> = (0..n)
            .filter(|&k| e.eigenvalues[k] > 0.0)
            .map(|k| (e.eigenvalues[k], 2.0 * e.eigenvectors[(0, k)].powi(2)))
            .collect();
        q.sort_by(|a, b| a.0.total_cmp(&b.0));
        q
    })
}

/// Gauss–Hermite nodes of [`half_normal_quadrature`] (even: no node at 0).
pub const QUAD_NODES: usize = 24;

/// One term's log-likelihood of residual r and its first two derivatives in r. `extra_var` is
/// added to σ² (the emulator's predictive variance, nugget included, under `inflate`; 0 for a
/// simulation). Without discrepancy: −½ r²/v − ½ ln(v/σ²), v = σ² + extra_var; with it, the
/// scale mixture ln ∫ N(r; 0, v + δ²) p(δ) dδ · √(2πσ²), δ ~ half-normal(τ), by the fixed
/// quadrature. The constant keeps log L = 0 at r = 0 for an exact Gaussian term.
pub fn term_log_lik(t: &Term, r: f64, extra_var: f64) -> (f64, f64, f64) {
    let sig2 = t.sigma * t.sigma;
    let v0 = sig2 + extra_var;
    let one = [(0.0, 1.0)];
    let (nodes, tau): (&[(f64, f64)], f64) = match t.delta_scale {
        Some(tau) if tau > 0.0 => (half_normal_quadrature(), tau),
        _ => (&one, 0.0),
    };
    // log-sum-exp of ln w_j + ½ ln(σ²/v_j) − r²/(2 v_j), and the moments for the derivatives.
    let logs: Vec<(f64, f64)> = nodes
        .iter()
        .map(|(x, w)| {
            let v = v0 + (tau * x).powi(2);
            (w.ln() + 0.5 * (sig2 / v).ln() - 0.5 * r * r / v, v)
        })
        .collect();
    let mx = logs.iter().map(|l| l.0).fold(f64::NEG_INFINITY, f64::max);
    let (mut p, mut p1, mut p2) = (0.0, 0.0, 0.0);
    for (l, v) in &logs {
        let a = (l - mx).exp();
        p += a;
        p1 += a * (-r / v);
        p2 += a * (r * r / (v * v) - 1.0 / v);
    }
    let d1 = p1 / p;
    (mx + p.ln(), d1, p2 / p - d1 * d1)
}

/// The simulated log-likelihood of an evaluation (None when a term is missing): the same
/// terms as the MCMC's target, discrepancy included, without the emulator's variance.
pub fn log_likelihood(terms: &[Term], e: &Evaluation) -> Option<f64> {
    let mut s = 0.0;
    for t in terms {
        let (r, _) = t.residual(t.quantity_of(e)?);
        s += term_log_lik(t, r, 0.0).0;
    }
    Some(s)
}

/// Log prior density of parameter values.
pub fn log_prior(params: &[Parameter], x: &[f64]) -> f64 {
    params.iter().zip(x).map(|(p, v)| p.prior.ln_pdf(*v)).sum()
}
