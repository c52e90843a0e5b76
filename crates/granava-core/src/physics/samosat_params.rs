//! The parameters of `law = "samosat"` as a scene names them: AvaFrame's three calibrations
//! (standard, small, medium) and the choice among them by release volume (`variant`), with
//! AvaFrame 2.x's values as defaults (`avaframe/com1DFA/com1DFACfg.ini`, commit 21e4b94;
//! docs/MODEL.md, "samosAT").

use serde::{Deserialize, Serialize};

use super::param::ParamError;
use super::samosat::SamosatLaw;

/// Which of AvaFrame's calibrations a run uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SamosatVariant {
    /// By the release volume V (AvaFrame's `samosATAuto`, its default): small where
    /// V < `vol_class_small_m3`, medium where V < `vol_class_medium_m3`, else standard.
    #[default]
    Auto,
    /// AvaFrame's `samosAT`.
    Standard,
    /// AvaFrame's `samosATSmall` (calibrated for releases under 25 000 m³).
    Small,
    /// AvaFrame's `samosATMedium` (calibrated for releases under 60 000 m³).
    Medium,
}

impl SamosatVariant {
    /// The name summary.json and the messages use.
    pub fn name(self) -> &'static str {
        match self {
            SamosatVariant::Auto => "auto",
            SamosatVariant::Standard => "standard",
            SamosatVariant::Small => "small",
            SamosatVariant::Medium => "medium",
        }
    }
}

/// One calibration of the law: AvaFrame's mu, tau0, Rs0, kappa, R, B.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamosatSet {
    /// Coulomb coefficient μ (dimensionless).
    pub mu: f64,
    /// Yield stress τ0 (Pa).
    #[serde(default)]
    pub tau0_pa: f64,
    /// Rs0 (dimensionless). Default 0.222.
    #[serde(default = "rs0")]
    pub rs0: f64,
    /// κ (dimensionless). Default 0.43.
    #[serde(default = "kappa")]
    pub kappa: f64,
    /// Roughness length R (m). Default 0.05.
    #[serde(default = "r_m")]
    pub r_m: f64,
    /// B (dimensionless). Default 4.13.
    #[serde(default = "b")]
    pub b: f64,
}

fn rs0() -> f64 {
    0.222
}
fn kappa() -> f64 {
    0.43
}
fn r_m() -> f64 {
    0.05
}
fn b() -> f64 {
    4.13
}

impl SamosatSet {
    /// AvaFrame's calibration with Coulomb coefficient `mu` (the three differ only there).
    pub const fn avaframe(mu: f64) -> Self {
        Self {
            mu,
            tau0_pa: 0.0,
            rs0: 0.222,
            kappa: 0.43,
            r_m: 0.05,
            b: 4.13,
        }
    }
    /// `musamosat` 0.155.
    pub const STANDARD: Self = Self::avaframe(0.155);
    /// `musamosatsmall` 0.22.
    pub const SMALL: Self = Self::avaframe(0.22);
    /// `musamosatmedium` 0.17.
    pub const MEDIUM: Self = Self::avaframe(0.17);

    /// Checks each value; `prefix` is where the set is in the scene (`friction.` or
    /// `friction.small.`), so that the message names the key.
    pub fn validate(&self, prefix: &str) -> Result<(), ParamError> {
        let bad = |key: &str, what: &str, v: f64| {
            Err(ParamError(format!("{prefix}{key} must be {what}, got {v}")))
        };
        if !(0.0..10.0).contains(&self.mu) {
            return bad(
                "mu",
                "a friction coefficient in [0, 10) (AvaFrame's 0.155 standard, 0.22 small, 0.17 medium)",
                self.mu,
            );
        }
        if !(self.tau0_pa.is_finite() && self.tau0_pa >= 0.0) {
            return bad(
                "tau0_pa",
                "a yield stress ≥ 0 in Pa (AvaFrame's 0)",
                self.tau0_pa,
            );
        }
        for (key, v, what) in [
            ("rs0", self.rs0, "positive (AvaFrame's 0.222)"),
            (
                "kappa",
                self.kappa,
                "a positive Kármán constant (AvaFrame's 0.43)",
            ),
            (
                "r_m",
                self.r_m,
                "a positive roughness length in m (AvaFrame's 0.05)",
            ),
            (
                "b",
                self.b,
                "positive, the log profile's constant (AvaFrame's 4.13)",
            ),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, what, v);
            }
        }
        Ok(())
    }

    /// The law of this set at flow density `rho` (kg/m³).
    pub fn law(&self, rho: f64) -> SamosatLaw {
        SamosatLaw {
            mu: self.mu,
            tau0_pa: self.tau0_pa,
            rs0: self.rs0,
            kappa: self.kappa,
            r_m: self.r_m,
            b: self.b,
            rho,
        }
    }
}

/// `[friction]` with `law = "samosat"`: the standard set's keys at the top, the small and
/// medium sets in `[friction.small]` and `[friction.medium]` (as AvaFrame's `musamosat`,
/// `musamosatsmall`, `musamosatmedium`, …), and the volume classes of `variant = "auto"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamosatParams {
    pub variant: SamosatVariant,
    pub mu: f64,
    pub tau0_pa: f64,
    pub rs0: f64,
    pub kappa: f64,
    pub r_m: f64,
    pub b: f64,
    pub small: SamosatSet,
    pub medium: SamosatSet,
    /// Release volume (m³) below which `auto` takes the small set (AvaFrame's `volClassSmall`).
    pub vol_class_small_m3: f64,
    /// Release volume (m³) below which `auto` takes the medium set (`volClassMedium`).
    pub vol_class_medium_m3: f64,
}

impl Default for SamosatParams {
    fn default() -> Self {
        let s = SamosatSet::STANDARD;
        Self {
            variant: SamosatVariant::Auto,
            mu: s.mu,
            tau0_pa: s.tau0_pa,
            rs0: s.rs0,
            kappa: s.kappa,
            r_m: s.r_m,
            b: s.b,
            small: SamosatSet::SMALL,
            medium: SamosatSet::MEDIUM,
            vol_class_small_m3: 25_000.0,
            vol_class_medium_m3: 60_000.0,
        }
    }
}

impl SamosatParams {
    /// The standard set (the top-level keys).
    pub fn standard(&self) -> SamosatSet {
        SamosatSet {
            mu: self.mu,
            tau0_pa: self.tau0_pa,
            rs0: self.rs0,
            kappa: self.kappa,
            r_m: self.r_m,
            b: self.b,
        }
    }

    /// Checks every set and the volume classes, naming the offending key.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.standard().validate("friction.")?;
        self.small.validate("friction.small.")?;
        self.medium.validate("friction.medium.")?;
        let (s, m) = (self.vol_class_small_m3, self.vol_class_medium_m3);
        if !(s.is_finite() && s >= 0.0) {
            return Err(ParamError(format!(
                "friction.vol_class_small_m3 must be a volume ≥ 0 in m³ (AvaFrame's 25000), got {s}"
            )));
        }
        if !(m.is_finite() && m >= s) {
            return Err(ParamError(format!(
                "friction.vol_class_medium_m3 must be a volume in m³ at least friction.vol_class_small_m3 = {s} (AvaFrame's 60000), got {m}"
            )));
        }
        Ok(())
    }

    /// The variant a release of `volume_m3` runs with: the one named, or for `auto`
    /// AvaFrame's rule (`checkCfg.checkCfgFrictionModel`): small if V < small class, medium if
    /// V < medium class, else standard. (At V equal to the medium class AvaFrame's code picks
    /// none and fails; its docstring, followed here, says standard.)
    pub fn choose(&self, volume_m3: f64) -> SamosatVariant {
        match self.variant {
            SamosatVariant::Auto if volume_m3 < self.vol_class_small_m3 => SamosatVariant::Small,
            SamosatVariant::Auto if volume_m3 < self.vol_class_medium_m3 => SamosatVariant::Medium,
            SamosatVariant::Auto => SamosatVariant::Standard,
            v => v,
        }
    }

    /// The parameter set of a variant other than `auto` (`auto` gives the standard set).
    pub fn set(&self, v: SamosatVariant) -> SamosatSet {
        match v {
            SamosatVariant::Small => self.small,
            SamosatVariant::Medium => self.medium,
            SamosatVariant::Standard | SamosatVariant::Auto => self.standard(),
        }
    }
}

/// Which calibration a run used, for summary.json.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SamosatChoice {
    /// `standard`, `small` or `medium`.
    pub variant: SamosatVariant,
    /// Whether `variant = "auto"` chose it.
    pub auto: bool,
    /// The release volume (m³) it was chosen by: primary and secondary releases, h/cosθ over
    /// the cell area, as AvaFrame's `fetchRelVolume` with `secRelArea`.
    pub release_volume_m3: f64,
    #[serde(skip)]
    pub law: SamosatLaw,
}

/// The samosAT law a scene names: its parameters and, once the release is known
/// (`Scene::resolve_friction`), the calibration chosen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "SamosatParams", into = "SamosatParams")]
pub struct Samosat {
    pub params: SamosatParams,
    pub choice: Option<SamosatChoice>,
}

impl From<SamosatParams> for Samosat {
    fn from(params: SamosatParams) -> Self {
        Self {
            params,
            choice: None,
        }
    }
}

impl From<Samosat> for SamosatParams {
    fn from(s: Samosat) -> Self {
        s.params
    }
}

impl Samosat {
    /// Chooses the calibration for a release of `volume_m3` at flow density `rho`.
    pub fn resolve(&mut self, volume_m3: f64, rho: f64) {
        let variant = self.params.choose(volume_m3);
        self.choice = Some(SamosatChoice {
            variant,
            auto: self.params.variant == SamosatVariant::Auto,
            release_volume_m3: volume_m3,
            law: self.params.set(variant).law(rho),
        });
    }

    /// The law the run uses; before `resolve`, the named variant's (standard for `auto`) at
    /// granava's default density 300 kg/m³, for the uses that come before the release is known
    /// (a run refuses an unresolved law, `Friction::unresolved`).
    pub fn law(&self) -> SamosatLaw {
        match &self.choice {
            Some(c) => c.law,
            None => self.params.set(self.params.variant).law(300.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_chooses_by_avaframe_volume_classes() {
        let p = SamosatParams::default();
        assert_eq!(p.choose(0.0), SamosatVariant::Small);
        assert_eq!(p.choose(24_999.9), SamosatVariant::Small);
        assert_eq!(p.choose(25_000.0), SamosatVariant::Medium);
        assert_eq!(p.choose(59_999.9), SamosatVariant::Medium);
        assert_eq!(p.choose(60_000.0), SamosatVariant::Standard);
        assert_eq!(p.choose(1e7), SamosatVariant::Standard);
        let fixed = SamosatParams {
            variant: SamosatVariant::Small,
            ..p
        };
        assert_eq!(fixed.choose(1e7), SamosatVariant::Small);
    }
}
