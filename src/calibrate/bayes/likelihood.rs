//! The likelihood of the Bayesian calibration: one Gaussian residual term per observed
//! quantity of the site (see the noise model in [`crate::calibrate::bayes`]), and the log prior.

use crate::calibrate::problem::{Calibration, Evaluation, Parameter};
use crate::site::Volume;

/// What a term compares.
#[derive(Clone, Debug, PartialEq)]
pub enum TermKind {
    /// 1 − soft CSI.
    Area,
    /// Simulated runout (m) against the observed one.
    Runout { obs_m: f64 },
    /// ln of the deposit volume against [lo, hi] (lo = hi for a value).
    Volume { lo: f64, hi: f64 },
    /// ln of the volume at the i-th `flow_volumes` time.
    FlowVolume { i: usize, obs: f64 },
}

/// One residual term of the likelihood.
#[derive(Clone, Debug)]
pub struct Term {
    pub name: String,
    /// What the emulator of this term models.
    pub quantity: String,
    pub kind: TermKind,
    pub sigma: f64,
}

impl Term {
    /// The simulated quantity of an evaluation (None when failed or missing).
    pub fn quantity_of(&self, e: &Evaluation) -> Option<f64> {
        let r = e.report.as_ref()?;
        let v = match &self.kind {
            TermKind::Area => 1.0 - r.soft_csi?,
            TermKind::Runout { .. } => r.sim_runout_m.unwrap_or(0.0),
            TermKind::Volume { .. } => r.sim_volume_m3.filter(|v| *v > 0.0)?.ln(),
            TermKind::FlowVolume { i, .. } => {
                let v = *e.flow_volumes_m3.get(*i)?;
                if v > 0.0 { v.ln() } else { return None }
            }
        };
        v.is_finite().then_some(v)
    }
    /// The residual of a quantity value, and its derivative.
    pub fn residual(&self, y: f64) -> (f64, f64) {
        match &self.kind {
            TermKind::Area => (y, 1.0),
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
        }
    }
    /// The observation, as the report states it.
    pub fn observed(&self) -> String {
        match &self.kind {
            TermKind::Area => "outline (1 − soft CSI → 0)".into(),
            TermKind::Runout { obs_m } => format!("runout {obs_m:.1} m"),
            TermKind::Volume { lo, hi } if lo == hi => format!("{:.4e} m³", lo.exp()),
            TermKind::Volume { lo, hi } => format!("{:.3e}–{:.3e} m³", lo.exp(), hi.exp()),
            TermKind::FlowVolume { obs, .. } => format!("{:.4e} m³", obs.exp()),
        }
    }
}

/// The likelihood's terms for a calibration's site.
pub fn terms(cal: &Calibration) -> Vec<Term> {
    let lk = &cal.file.likelihood;
    let mut t = Vec::new();
    if cal.site.affected.is_some() {
        t.push(Term {
            name: "area".into(),
            quantity: "1 − soft CSI".into(),
            kind: TermKind::Area,
            sigma: lk.area_sigma,
        });
    }
    if let Some(o) = cal.obs_runout_m {
        t.push(Term {
            name: "runout".into(),
            quantity: "runout along the thalweg (m)".into(),
            kind: TermKind::Runout { obs_m: o },
            sigma: lk.runout_sigma_m,
        });
    }
    match cal.site.deposit_volume {
        Some(Volume::Value { value_m3, sigma_m3 }) if value_m3 > 0.0 => {
            let s = lk.volume_sigma.unwrap_or(if sigma_m3 > 0.0 {
                sigma_m3 / value_m3
            } else {
                0.05
            });
            t.push(Term {
                name: "volume".into(),
                quantity: "ln deposit volume".into(),
                kind: TermKind::Volume {
                    lo: value_m3.ln(),
                    hi: value_m3.ln(),
                },
                sigma: s,
            });
        }
        Some(Volume::Range { min_m3, max_m3 }) if min_m3 > 0.0 => t.push(Term {
            name: "volume".into(),
            quantity: "ln deposit volume".into(),
            kind: TermKind::Volume {
                lo: min_m3.ln(),
                hi: max_m3.ln(),
            },
            sigma: lk.volume_sigma.unwrap_or(0.1),
        }),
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
            });
        }
    }
    t
}

/// The simulated log-likelihood of an evaluation (None when a term is missing).
pub fn log_likelihood(terms: &[Term], e: &Evaluation) -> Option<f64> {
    let mut s = 0.0;
    for t in terms {
        let (r, _) = t.residual(t.quantity_of(e)?);
        s -= 0.5 * (r / t.sigma).powi(2);
    }
    Some(s)
}

/// Log prior density of parameter values.
pub fn log_prior(params: &[Parameter], x: &[f64]) -> f64 {
    params.iter().zip(x).map(|(p, v)| p.prior.ln_pdf(*v)).sum()
}
