//! Dry Coulomb friction: a constant coefficient μ_b = μ.

use super::basal::{BasalLanes, BasalState, FrictionLaw};
use super::select::{max, max4};
use wide::f64x4;

/// Coulomb friction with coefficient `mu` (tan of the friction angle).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Coulomb {
    pub mu: f64,
}

impl FrictionLaw for Coulomb {
    #[inline]
    fn mu(&self, _s: &BasalState) -> f64 {
        self.mu
    }

    #[inline]
    fn mu4(&self, _s: &BasalLanes) -> f64x4 {
        f64x4::splat(self.mu)
    }

    #[inline]
    fn mu_static(&self, _s: &BasalState) -> f64 {
        self.mu
    }

    /// Closed form: m + a μ = m*.
    #[inline]
    fn implicit_momentum(&self, m_star: f64, a: f64, _w: f64, _s: &BasalState) -> f64 {
        max(m_star - a * self.mu, 0.0)
    }

    #[inline]
    fn implicit_momentum4(&self, m_star: f64x4, a: f64x4, _w: f64x4, _s: &BasalLanes) -> f64x4 {
        max4(m_star - a * f64x4::splat(self.mu), f64x4::splat(0.0))
    }
}
