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

use super::granular::{GranularLaw, GranularParams, ResistanceForm};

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

/// The granular law with its state-independent constants computed once (serde goes through
/// `GranularParams`, so a scene names only the parameters).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "GranularParams", into = "GranularParams")]
pub struct Granular {
    pub params: GranularParams,
    pub law: GranularLaw,
}

impl From<GranularParams> for Granular {
    fn from(params: GranularParams) -> Self {
        let law = params.law();
        Self { params, law }
    }
}

impl From<Granular> for GranularParams {
    fn from(g: Granular) -> Self {
        g.params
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
    /// The paper's granular law (MODEL.md §1–3): φ′, δ, and the constants of §6.
    Granular(Box<Granular>),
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
            Friction::Granular(ref g) => g.params.validate(),
        }
    }

    /// Slope (tan θ) at or below which a slow flow is a plug and may deposit: α tan φ_s for the
    /// granular law, μ for Coulomb and Voellmy.
    pub fn plug_tan(&self) -> f64 {
        match *self {
            Friction::Coulomb { mu } | Friction::Voellmy { mu, .. } => mu,
            Friction::Granular(ref g) => g.law.plug_tan(),
        }
    }
}

fn check_mu(mu: f64) -> Result<(), String> {
    if (0.0..10.0).contains(&mu) {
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
            Friction::Granular(ref g) => g.law.mu(s),
        }
    }

    #[inline]
    fn mu_static(&self, _s: &BasalState) -> f64 {
        match *self {
            Friction::Coulomb { mu } | Friction::Voellmy { mu, .. } => mu,
            Friction::Granular(ref g) => g.law.mu_static(),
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
            Friction::Granular(ref g) => match g.law.form {
                ResistanceForm::Regularised => granular_implicit(&g.law, m_star, a, w, s),
                ResistanceForm::PaperLiteral => {
                    // μ_b = c u² (printed Eq. 10): m + a c w² m² = m*.
                    let c = g.law.paper_literal(&BasalState { speed: 1.0, ..*s });
                    let b = a * c * w * w;
                    2.0 * m_star / (1.0 + (1.0 + 4.0 * b * m_star).sqrt())
                }
            },
        }
    }
}

/// Closed-form backward-Euler step for the regularised granular law. With x = m·w/V_g the law
/// is linear in x in the plug regime (μ = a + Bx) and, in the shear regime, x is a quadratic in
/// the shear variable s (Bx = s² + A′B s + b − a, μ = b + s²); both give a quadratic.
fn granular_implicit(l: &GranularLaw, m_star: f64, imp: f64, w: f64, s: &BasalState) -> f64 {
    if m_star <= imp * l.a {
        return 0.0;
    }
    let vg = (super::G * s.h.max(1e-9) * s.cos_theta).sqrt();
    let (a, b, bb) = (l.a, l.b, l.big_b);
    // Plug: m (1 + imp·B·w/V_g) = m* − imp·a.
    let m = (m_star - imp * a) / (1.0 + imp * bb * w / vg);
    let x0 = (b - a) / bb;
    if m * w / vg <= x0 {
        return m;
    }
    // Shear: c (s² + q s + b − a) + imp (b + s²) = m*, c = V_g/(w B), q = A′B.
    let q = 0.4 * (s.h.max(1e-9) / l.d_p1()) * l.sqrt_cs0_over_ksum(s.c1) * bb;
    let c = vg / (w * bb);
    let qa = c + imp;
    let qb = c * q;
    let qc = c * (b - a) + imp * b - m_star;
    // qc < 0 here (the plug root overshot x0); the positive root, without cancellation.
    let sq = 2.0 * (-qc) / (qb + (qb * qb - 4.0 * qa * qc).sqrt());
    c * (sq * sq + q * sq + b - a)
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
    fn granular_closed_form_matches_generic_root() {
        for p in [
            GranularParams::default(),
            GranularParams {
                phi_prime: 0.125,
                delta_deg: 5.0,
                ..Default::default()
            },
            GranularParams {
                form: ResistanceForm::PaperLiteral,
                ..Default::default()
            },
        ] {
            let f = Friction::Granular(Box::new(p.into()));
            for c1 in [0.0, 0.3] {
                let s = BasalState {
                    h: 2.0,
                    speed: 0.0,
                    cos_theta: 0.7,
                    tan_theta: 1.0,
                    c1,
                };
                for m_star in [0.01, 1.0, 10.0, 60.0, 300.0] {
                    let (a, w) = (0.05 * 9.81 * 2.0, 0.9 / 2.5);
                    let exact = f.implicit_momentum(m_star, a, w, &s);
                    let generic = Generic(f.clone()).implicit_momentum(m_star, a, w, &s);
                    assert!(
                        (exact - generic).abs() <= 1e-9 * m_star.max(1.0),
                        "{m_star}: {exact} vs {generic}"
                    );
                }
            }
        }
    }

    #[test]
    fn granular_scene_syntax() {
        let f: Friction =
            toml::from_str("law = \"granular\"\nphi_prime = 0.125\ndelta_deg = 5.0\n").unwrap();
        let Friction::Granular(g) = &f else {
            panic!("{f:?}")
        };
        assert_eq!(g.params.phi_prime, 0.125);
        assert_eq!(g.params.cs0, 0.56);
        assert!(toml::from_str::<Friction>("law = \"granular\"\nphi_primes = 0.1\n").is_err());
        let back = toml::to_string(&f).unwrap();
        assert!(
            back.contains("law = \"granular\"") && back.contains("phi_prime = 0.125"),
            "{back}"
        );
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
