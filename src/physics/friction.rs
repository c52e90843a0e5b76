//! Basal friction laws behind one interface.
//!
//! Every law is written as an effective friction coefficient μ_b ≥ 0 such that the basal shear
//! stress per unit bed area is τ_b = ρ g h cosθ μ_b, opposite to the slope-parallel velocity
//! (h: slope-normal depth). The implicit friction step of the solver relies on two properties,
//! stated here because each law must keep them:
//! - μ_b is non-decreasing in the speed, so the implicit equation has one root;
//! - `mu_static` (μ_b at zero speed) is the yield coefficient: below it a flow at rest stays at
//!   rest, and the implicit step sets the momentum to zero rather than reversing it.

use serde::{Deserialize, Serialize};

/// Local flow state a friction law may depend on.
#[derive(Clone, Copy, Debug)]
pub struct BasalState {
    /// Slope-normal flow depth h (m).
    pub h: f64,
    /// Slope-parallel speed |u| (m/s).
    pub speed: f64,
    /// cos θ of the bed inclination.
    pub cos_theta: f64,
    /// tan θ of the bed inclination (≥ 0).
    pub tan_theta: f64,
    /// Snowball volume fraction c1 (0 for laws that ignore it).
    pub c1: f64,
}

/// A basal friction law.
pub trait FrictionLaw {
    /// Effective friction coefficient μ_b (dimensionless); non-decreasing in `s.speed`.
    fn mu(&self, s: &BasalState) -> f64;
    /// Yield coefficient at rest: μ_b at zero speed.
    fn mu_static(&self, s: &BasalState) -> f64 {
        self.mu(&BasalState { speed: 0.0, ..*s })
    }
    /// Solves the backward-Euler friction update for the magnitude of the momentum:
    /// find m ≥ 0 with `m + a·μ_b(m·w) = m_star`, where `a` (m²/s) is the friction impulse per
    /// unit μ over the step and `w` (1/m) turns momentum into slope-parallel speed. Returns 0 when
    /// the impulse at rest already exceeds `m_star`: friction stops a flow, never reverses it.
    fn implicit_momentum(&self, m_star: f64, a: f64, w: f64, s: &BasalState) -> f64 {
        if m_star <= a * self.mu_static(s) {
            return 0.0;
        }
        // g(m) = m + a μ(m w) − m_star is increasing, g(0) < 0 ≤ g(m_star): bisect, then polish
        // with secant steps; 60 halvings reach round-off on any bracket.
        let g = |m: f64| m + a * self.mu(&BasalState { speed: m * w, ..*s }) - m_star;
        let (mut lo, mut hi) = (0.0, m_star);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if g(mid) > 0.0 {
                hi = mid;
            } else {
                lo = mid;
            }
            if hi - lo <= 1e-14 * m_star {
                break;
            }
        }
        0.5 * (lo + hi)
    }
}

/// The friction laws a scene can name.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "law", rename_all = "snake_case", deny_unknown_fields)]
pub enum Friction {
    /// Dry Coulomb friction: μ_b = μ (dimensionless, tan of the friction angle).
    Coulomb { mu: f64 },
    /// Voellmy: τ_b = μ ρ g h cosθ + ρ g u²/ξ, i.e. μ_b = μ + u²/(ξ h cosθ); ξ in m/s².
    Voellmy { mu: f64, xi: f64 },
}

impl Friction {
    /// Checks the parameters, naming the offending key.
    pub fn validate(&self) -> Result<(), String> {
        match *self {
            Friction::Coulomb { mu } => check_mu(mu),
            Friction::Voellmy { mu, xi } => {
                check_mu(mu)?;
                if !(xi.is_finite() && xi > 0.0) {
                    return Err(format!(
                        "friction.xi must be a positive turbulence coefficient in m/s² (typ. 400–4000), got {xi}"
                    ));
                }
                Ok(())
            }
        }
    }
}

fn check_mu(mu: f64) -> Result<(), String> {
    if mu.is_finite() && mu >= 0.0 && mu < 10.0 {
        Ok(())
    } else {
        Err(format!(
            "friction.mu must be a friction coefficient in [0, 10) (tan of the friction angle), got {mu}"
        ))
    }
}

impl FrictionLaw for Friction {
    #[inline]
    fn mu(&self, s: &BasalState) -> f64 {
        match *self {
            Friction::Coulomb { mu } => mu,
            Friction::Voellmy { mu, xi } => {
                mu + s.speed * s.speed / (xi * (s.h * s.cos_theta).max(1e-12))
            }
        }
    }

    #[inline]
    fn implicit_momentum(&self, m_star: f64, a: f64, w: f64, s: &BasalState) -> f64 {
        match *self {
            Friction::Coulomb { mu } => (m_star - a * mu).max(0.0),
            Friction::Voellmy { mu, xi } => {
                // m + a μ + b m² = m*, b = a w² / (ξ h cosθ): the positive root, written so that it
                // does not cancel when b m* is small.
                let r = m_star - a * mu;
                if r <= 0.0 {
                    return 0.0;
                }
                let b = a * w * w / (xi * (s.h * s.cos_theta).max(1e-12));
                2.0 * r / (1.0 + (1.0 + 4.0 * b * r).sqrt())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn st(speed: f64) -> BasalState {
        BasalState {
            h: 1.5,
            speed,
            cos_theta: 0.8,
            tan_theta: 0.75,
            c1: 0.0,
        }
    }

    /// A law without a closed form, to check the generic solver against the closed forms.
    struct Generic(Friction);
    impl FrictionLaw for Generic {
        fn mu(&self, s: &BasalState) -> f64 {
            self.0.mu(s)
        }
    }

    #[test]
    fn closed_forms_match_generic_root() {
        for f in [
            Friction::Coulomb { mu: 0.3 },
            Friction::Voellmy {
                mu: 0.2,
                xi: 1000.0,
            },
        ] {
            for m_star in [0.01, 1.0, 30.0, 200.0] {
                let (a, w) = (0.7, 1.0 / 1.5);
                let exact = f.implicit_momentum(m_star, a, w, &st(0.0));
                let generic = Generic(f.clone()).implicit_momentum(m_star, a, w, &st(0.0));
                assert!(
                    (exact - generic).abs() <= 1e-10 * m_star.max(1.0),
                    "{f:?} {m_star}: {exact} vs {generic}"
                );
                if exact > 0.0 {
                    let resid = exact + a * f.mu(&st(exact * w)) - m_star;
                    assert!(resid.abs() < 1e-9 * m_star);
                }
            }
        }
    }

    #[test]
    fn friction_stops_but_never_reverses() {
        let f = Friction::Voellmy { mu: 0.3, xi: 500.0 };
        assert_eq!(f.implicit_momentum(0.2, 1.0, 1.0, &st(0.0)), 0.0);
        let m = f.implicit_momentum(5.0, 1.0, 1.0, &st(0.0));
        assert!(m > 0.0 && m < 5.0);
    }

    #[test]
    fn validation_names_the_key() {
        assert!(
            Friction::Voellmy { mu: 0.2, xi: -1.0 }
                .validate()
                .unwrap_err()
                .contains("friction.xi")
        );
        assert!(
            Friction::Coulomb { mu: f64::NAN }
                .validate()
                .unwrap_err()
                .contains("friction.mu")
        );
    }
}
