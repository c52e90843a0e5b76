//! Mass exchange with the snow cover and snowball flocculation (docs/MODEL.md §4–5, Eqs. 17–21, 25):
//! the settings a scene gives, and the per-cell updates the solver applies once per step. Pure
//! functions of local state; the solver owns the bookkeeping.

use serde::{Deserialize, Serialize};

use super::granular::FlocculationVolume;
use super::param::ParamError;

/// Snow properties: temperature and the flocculation law (Eqs. 17–18).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Snow {
    /// Snow temperature T_s (°C). Default −6 (the paper's dry case).
    pub temperature_c: f64,
    /// Flocculation temperature constant a of Eq. 18 (°C). Default 0.8.
    pub a_c: f64,
    /// Transport n∞ and form snowballs (acts with the granular law only). Default true.
    pub flocculation: bool,
    /// The solid volume V of Eq. 17. Default particle_volume (as printed).
    pub volume: FlocculationVolume,
}

impl Default for Snow {
    fn default() -> Self {
        Self {
            temperature_c: -6.0,
            a_c: 0.8,
            flocculation: true,
            volume: FlocculationVolume::ParticleVolume,
        }
    }
}

/// Erosion at the head (Eq. 21): i_e = D_n |U| / L_h.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Erosion {
    /// Erode where the scene has erodible snow. Default true.
    pub enabled: bool,
    /// Erosion head length L_h (m). Default 100 (the paper).
    pub head_length_m: f64,
    /// No erosion below this speed (m/s). Default 0.5 (the paper's U_min).
    pub u_min_m_s: f64,
}

impl Default for Erosion {
    fn default() -> Self {
        Self {
            enabled: true,
            head_length_m: 100.0,
            u_min_m_s: 0.5,
        }
    }
}

/// Deposition of a slow flow in the plug regime (Eq. 20): the layer stops within ΔT.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Deposition {
    /// On, off, or (unset) on for the granular law only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub enabled: Option<bool>,
    /// Speed (m/s) at or below which a plug deposits. Default 0.5 (the paper's U_min).
    pub u_min_m_s: f64,
    /// Relaxation time ΔT of Eq. 20 (s; assumed, the paper gives none). Default 2.
    pub relax_time_s: f64,
}

impl Default for Deposition {
    fn default() -> Self {
        Self {
            enabled: None,
            u_min_m_s: 0.5,
            relax_time_s: 2.0,
        }
    }
}

impl Snow {
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(self.temperature_c.is_finite()
            && self.temperature_c <= 0.0
            && self.temperature_c > -60.0)
        {
            return Err(ParamError(format!(
                "snow.temperature_c must be in (−60, 0] °C, got {}",
                self.temperature_c
            )));
        }
        if !(self.a_c > 0.0 && self.a_c.is_finite()) {
            return Err(ParamError(format!(
                "snow.a_c (flocculation temperature constant) must be positive, got {}",
                self.a_c
            )));
        }
        Ok(())
    }
}

impl Erosion {
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(self.head_length_m > 0.0 && self.head_length_m.is_finite()) {
            return Err(ParamError(format!(
                "erosion.head_length_m (L_h) must be positive, got {}",
                self.head_length_m
            )));
        }
        if !(self.u_min_m_s >= 0.0) {
            return Err(ParamError(format!(
                "erosion.u_min_m_s must be ≥ 0, got {}",
                self.u_min_m_s
            )));
        }
        Ok(())
    }
}

impl Deposition {
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(self.relax_time_s > 0.0 && self.relax_time_s.is_finite()) {
            return Err(ParamError(format!(
                "deposition.relax_time_s (ΔT) must be positive, got {}",
                self.relax_time_s
            )));
        }
        if !(self.u_min_m_s >= 0.0) {
            return Err(ParamError(format!(
                "deposition.u_min_m_s must be ≥ 0, got {}",
                self.u_min_m_s
            )));
        }
        Ok(())
    }
}

/// Depth (m, slope-normal) eroded over dt by a head moving at `speed`, from a cover whose
/// initial depth is `d_n` with `left` still in place: D_n |U| dt / L_h, never more than is left.
#[inline]
pub fn eroded_depth(d_n: f64, left: f64, speed: f64, dt: f64, head_length_m: f64) -> f64 {
    (d_n * speed * dt / head_length_m).min(left).max(0.0)
}

/// Fraction of the layer that remains flowing after dt of deposition (Eq. 20, integrated
/// exactly so it never overshoots): e^{−dt/ΔT}.
#[inline]
pub fn deposition_keep(dt: f64, relax_time_s: f64) -> f64 {
    (-dt / relax_time_s).exp()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erosion_never_takes_more_than_is_left() {
        assert!((eroded_depth(2.5, 2.5, 40.0, 0.1, 100.0) - 0.1).abs() < 1e-15);
        assert_eq!(eroded_depth(2.5, 0.05, 40.0, 0.1, 100.0), 0.05);
        assert_eq!(eroded_depth(2.5, 0.0, 40.0, 0.1, 100.0), 0.0);
    }

    #[test]
    fn deposition_is_exponential_and_composes() {
        let k = deposition_keep(0.3, 2.0) * deposition_keep(0.7, 2.0);
        assert!((k - deposition_keep(1.0, 2.0)).abs() < 1e-15);
        assert!(deposition_keep(100.0, 2.0) < 1e-20);
    }

    #[test]
    fn settings_reject_bad_values_naming_the_key() {
        assert!(
            Snow {
                temperature_c: 3.0,
                ..Default::default()
            }
            .validate()
            .unwrap_err()
            .0
            .contains("snow.temperature_c")
        );
        assert!(
            Erosion {
                head_length_m: 0.0,
                ..Default::default()
            }
            .validate()
            .unwrap_err()
            .0
            .contains("erosion.head_length_m")
        );
        assert!(
            Deposition {
                relax_time_s: -1.0,
                ..Default::default()
            }
            .validate()
            .unwrap_err()
            .0
            .contains("relax_time_s")
        );
    }
}
