//! Voellmy friction: τ_b = μ ρ g h cosθ + ρ g u²/ξ, i.e. μ_b = μ + u²/(ξ h cosθ).

use super::basal::{BasalState, FrictionLaw};
use super::select::max;

/// Voellmy friction: dry coefficient `mu`, turbulence coefficient `xi` (m/s²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Voellmy {
    pub mu: f64,
    pub xi: f64,
}

impl FrictionLaw for Voellmy {
    #[inline]
    fn mu(&self, s: &BasalState) -> f64 {
        self.mu + s.speed * s.speed / (self.xi * max(s.h * s.cos_theta, 1e-12))
    }

    #[inline]
    fn mu_static(&self, _s: &BasalState) -> f64 {
        self.mu
    }

    #[inline]
    fn implicit_momentum(&self, m_star: f64, a: f64, w: f64, s: &BasalState) -> f64 {
        // m + a μ + b m² = m*, b = a w² / (ξ h cosθ): the positive root, written so that it
        // does not cancel when b m* is small.
        let r = m_star - a * self.mu;
        if r <= 0.0 {
            return 0.0;
        }
        let b = a * w * w / (self.xi * max(s.h * s.cos_theta, 1e-12));
        2.0 * r / (1.0 + (1.0 + 4.0 * b * r).sqrt())
    }
}
