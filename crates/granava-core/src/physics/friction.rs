//! The friction law a scene names (`Friction`): its parameters, their validation, and the
//! dispatch to the law's own implementation of `FrictionLaw` (`coulomb`, `voellmy`,
//! `granular`, `samosat`). The properties every law keeps are stated in `basal`.

use serde::{Deserialize, Serialize};

use super::basal::{BasalState, FrictionLaw};
use super::coulomb::Coulomb;
pub use super::granular::Granular;
use super::param::ParamError;
use super::samosat_params::Samosat;
use super::voellmy::Voellmy;

/// The friction laws a scene can name.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "law", rename_all = "snake_case", deny_unknown_fields)]
pub enum Friction {
    /// Dry Coulomb friction: μ_b = μ (dimensionless, tan of the friction angle).
    Coulomb { mu: f64 },
    /// Voellmy: τ_b = μ ρ g h cosθ + ρ g u²/ξ, i.e. μ_b = μ + u²/(ξ h cosθ); ξ in m/s².
    Voellmy { mu: f64, xi: f64 },
    /// The paper's granular law (docs/MODEL.md §1–3): φ′, δ, and the constants of §6.
    Granular(Box<Granular>),
    /// AvaFrame's samosAT (com1DFA's default, docs/MODEL.md "samosAT"): three calibrations,
    /// chosen by `variant`, by default by the release volume.
    Samosat(Box<Samosat>),
}

impl Friction {
    /// Checks the parameters, naming the offending key.
    pub fn validate(&self) -> Result<(), ParamError> {
        match *self {
            Friction::Coulomb { mu } => check_mu(mu),
            Friction::Voellmy { mu, xi } => {
                check_mu(mu)?;
                if !(xi.is_finite() && xi > 0.0) {
                    return Err(ParamError(format!(
                        "friction.xi must be a positive turbulence coefficient in m/s² (typ. 400–4000), got {xi}"
                    )));
                }
                Ok(())
            }
            Friction::Granular(ref g) => g.params.validate(),
            Friction::Samosat(ref s) => s.params.validate(),
        }
    }

    /// What keeps a scene from running: a samosAT law whose calibration is not chosen yet
    /// (`Scene::resolve_friction` chooses it from the release).
    pub fn unresolved(&self) -> Option<String> {
        match self {
            Friction::Samosat(s) if s.choice.is_none() => Some(
                "friction: the samosAT calibration is not chosen yet (Scene::resolve_friction chooses it from the release volume)".into(),
            ),
            _ => None,
        }
    }

    /// Chooses what depends on the release: the samosAT calibration, by the release volume
    /// (m³) where `variant = "auto"`, at flow density `rho` (kg/m³). Other laws: nothing.
    pub fn resolve(&mut self, release_volume_m3: f64, rho: f64) {
        if let Friction::Samosat(s) = self {
            s.resolve(release_volume_m3, rho);
        }
    }

    /// Slope (tan θ) at or below which a slow flow is a plug and may deposit: α tan φ_s for the
    /// granular law, μ for Coulomb and Voellmy.
    pub fn plug_tan(&self) -> f64 {
        match *self {
            Friction::Coulomb { mu } | Friction::Voellmy { mu, .. } => mu,
            Friction::Granular(ref g) => g.law.plug_tan(),
            // μ_b at rest without the yield stress: 2μ.
            Friction::Samosat(ref s) => 2.0 * s.law().mu,
        }
    }
}

fn check_mu(mu: f64) -> Result<(), ParamError> {
    if (0.0..10.0).contains(&mu) {
        Ok(())
    } else {
        Err(ParamError(format!(
            "friction.mu must be a friction coefficient in [0, 10) (tan of the friction angle), got {mu}"
        )))
    }
}

impl FrictionLaw for Friction {
    #[inline]
    fn mu(&self, s: &BasalState) -> f64 {
        match *self {
            Friction::Coulomb { mu } => Coulomb { mu }.mu(s),
            Friction::Voellmy { mu, xi } => Voellmy { mu, xi }.mu(s),
            Friction::Granular(ref g) => g.law.mu(s),
            Friction::Samosat(ref l) => l.law().mu(s),
        }
    }

    #[inline]
    fn mu_static(&self, s: &BasalState) -> f64 {
        match *self {
            Friction::Coulomb { mu } => Coulomb { mu }.mu_static(s),
            Friction::Voellmy { mu, xi } => Voellmy { mu, xi }.mu_static(s),
            Friction::Granular(ref g) => FrictionLaw::mu_static(&g.law, s),
            Friction::Samosat(ref l) => l.law().mu_static(s),
        }
    }

    #[inline]
    fn implicit_momentum(&self, m_star: f64, a: f64, w: f64, s: &BasalState) -> f64 {
        match *self {
            Friction::Coulomb { mu } => Coulomb { mu }.implicit_momentum(m_star, a, w, s),
            Friction::Voellmy { mu, xi } => Voellmy { mu, xi }.implicit_momentum(m_star, a, w, s),
            Friction::Granular(ref g) => g.law.implicit_momentum(m_star, a, w, s),
            Friction::Samosat(ref l) => l.law().implicit_momentum(m_star, a, w, s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::granular::{GranularParams, ResistanceForm};

    fn st(speed: f64) -> BasalState {
        BasalState {
            h: 1.5,
            speed,
            cos_theta: 0.8,
            tan_theta: 0.75,
            c1: 0.0,
            k_sum: None,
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
                form: ResistanceForm::Paper,
                ..Default::default()
            },
        ] {
            let f = Friction::Granular(Box::new(p.into()));
            // tanθ 1.0: shear; 0.5: plug; 0.035: the paper form's hand-over band; 0: flat.
            for (c1, tan) in [
                (0.0, 1.0f64),
                (0.3, 1.0),
                (0.0, 0.5),
                (0.0, 0.035),
                (0.0, 0.0),
            ] {
                let s = BasalState {
                    h: 2.0,
                    speed: 0.0,
                    cos_theta: 1.0 / (1.0 + tan * tan).sqrt(),
                    tan_theta: tan,
                    c1,
                    k_sum: None,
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
                .0
                .contains("friction.xi")
        );
        assert!(
            Friction::Coulomb { mu: f64::NAN }
                .validate()
                .unwrap_err()
                .0
                .contains("friction.mu")
        );
    }
}
