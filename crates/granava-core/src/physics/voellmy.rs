//! Voellmy friction: τ_b = μ ρ g h cosθ + ρ g u²/ξ, i.e. μ_b = μ + u²/(ξ h cosθ).

use super::basal::{BasalLanes, BasalState, FrictionLaw};
use super::select::{max, max4};
use wide::f64x4;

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
    fn mu4(&self, s: &BasalLanes) -> f64x4 {
        let d = f64x4::splat(self.xi) * max4(s.h * s.cos_theta, f64x4::splat(1e-12));
        f64x4::splat(self.mu) + s.speed * s.speed / d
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

    #[inline]
    fn implicit_momentum4(&self, m_star: f64x4, a: f64x4, w: f64x4, s: &BasalLanes) -> f64x4 {
        let (zero, one) = (f64x4::splat(0.0), f64x4::splat(1.0));
        let r = m_star - a * f64x4::splat(self.mu);
        let xi = f64x4::splat(self.xi);
        let b = a * w * w / (xi * max4(s.h * s.cos_theta, f64x4::splat(1e-12)));
        let m = f64x4::splat(2.0) * r / (one + (one + f64x4::splat(4.0) * b * r).sqrt());
        r.simd_le(zero).select(zero, m)
    }
}
