//! The calibration file: every serde type of it (`[[parameter]]`, `[objective]`, `[soft]`,
//! `[optimiser]`, `[bayes]`, `[likelihood]`), the checks that need nothing but the file, and
//! the one reader of it ([`read_calibration_file`]), used by `granava calibrate` (whose
//! `calibrate::load` makes a checked problem of it) and by `granava hazard` (what a posterior
//! was conditioned on).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use granava_core::metrics::{Objective, SoftScale};
use granava_core::sampling::{DesignError, Dist, SOBOL_MAX_DIMS, SOBOL_MAX_POINTS, check_sobol};

/// A value of a calibration file out of its range; the message names the key and the fix.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ValueError(pub String);

/// Reads a calibration file: its types checked (unknown keys refused, with line and column),
/// its `site` made absolute (relative to the file's folder), and whether it has an
/// `[optimiser]` table (a file without one is a Bayesian calibration alone).
pub fn read_calibration_file(path: &Path) -> Result<(CalibFile, bool), crate::io::FileError> {
    let text = crate::io::read_toml_text(path, "calibration file")?;
    let mut file: CalibFile = crate::io::parse_toml(path, &text)?;
    let has_optimiser = text
        .parse::<toml::Table>()
        .is_ok_and(|t| t.contains_key("optimiser"));
    file.site = super::abs(path.parent().unwrap_or(Path::new(".")), &file.site);
    Ok((file, has_optimiser))
}

/// A calibration file (`granava calibrate CALIB.toml`; docs/calibration.md).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibFile {
    /// The site file (site.toml), relative to the calibration file.
    pub site: PathBuf,
    /// The free parameters.
    #[serde(default)]
    pub parameter: Vec<ParameterCfg>,
    #[serde(default)]
    pub objective: Objective,
    #[serde(default)]
    pub soft: SoftCfg,
    #[serde(default)]
    pub optimiser: OptimiserCfg,
    /// The Bayesian calibration (`calibrate::bayes`); its presence turns it on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bayes: Option<BayesCfg>,
    /// The noise model of the Bayesian likelihood.
    #[serde(default)]
    pub likelihood: LikelihoodCfg,
}

/// One free parameter: a numeric scene value by its dotted name, and its bounds.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParameterCfg {
    pub name: String,
    pub min: f64,
    pub max: f64,
    /// Starting value; default the middle of [min, max].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<f64>,
    /// Prior of the Bayesian calibration, truncated to [min, max]; default uniform on it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior: Option<Dist>,
}

/// The soft threshold of the soft CSI; the threshold itself is the site's `affected_by`.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SoftCfg {
    /// Logistic width (ln units on the log scale). Default 0.1.
    pub width: f64,
    /// Default "log".
    pub scale: SoftScale,
}

impl Default for SoftCfg {
    fn default() -> Self {
        Self {
            width: 0.1,
            scale: SoftScale::Log,
        }
    }
}

/// The optimiser of `[optimiser]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    NelderMead,
    ParticleSwarm,
}

/// The `[optimiser]` section.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimiserCfg {
    /// Default "nelder_mead".
    pub method: Method,
    /// Simulations in all (the evaluation budget). Default 60.
    pub max_evaluations: usize,
    /// Seed of the particle swarm's random draws. Default 1.
    pub seed: u64,
    /// Particles of the swarm. Default 8.
    pub particles: usize,
    /// Nelder–Mead stops when the standard deviation of the simplex costs falls below it.
    /// Default 1e-4.
    pub tolerance: f64,
}

impl Default for OptimiserCfg {
    fn default() -> Self {
        Self {
            method: Method::NelderMead,
            max_evaluations: 60,
            seed: 1,
            particles: 8,
            tolerance: 1e-4,
        }
    }
}

impl OptimiserCfg {
    /// Simulations the optimiser's first step needs for `n` parameters: the simplex or the
    /// swarm.
    pub fn first_step(&self, n: usize) -> usize {
        match self.method {
            Method::NelderMead => n + 1,
            Method::ParticleSwarm => self.particles,
        }
    }
}

/// The `[bayes]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BayesCfg {
    pub design: usize,
    pub active: usize,
    pub batch: usize,
    pub chains: usize,
    pub steps: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub burn_in: Option<usize>,
    pub seed: u64,
    pub rerun: usize,
    pub sobol_samples: usize,
    pub inflate: bool,
    /// Posterior draws re-run on the solver for the posterior predictive check (0: none).
    pub ppc: usize,
}

impl Default for BayesCfg {
    fn default() -> Self {
        Self {
            design: 30,
            active: 20,
            batch: 4,
            chains: 4,
            steps: 4000,
            burn_in: None,
            seed: 1,
            rerun: 5,
            sobol_samples: 4096,
            inflate: true,
            ppc: 8,
        }
    }
}

impl BayesCfg {
    /// MCMC steps dropped at the start of each chain; default half of them.
    pub fn burn_in(&self) -> usize {
        self.burn_in.unwrap_or(self.steps / 2)
    }

    /// Checks the settings for `n` free parameters; the message names the key.
    pub fn validate(&self, n: usize) -> Result<(), ValueError> {
        let least = (n + 2).max(4);
        if self.design < least {
            return Err(ValueError(format!(
                "`bayes.design` = {} is too small: the emulator needs at least {least} design simulations for {n} parameters (about 10 per parameter is a good start)",
                self.design
            )));
        }
        if self.active > 0 && self.batch == 0 {
            return Err(ValueError("`bayes.batch` must be at least 1".into()));
        }
        if self.chains < 2 {
            return Err(ValueError(format!(
                "`bayes.chains` must be at least 2 (R-hat compares chains), got {}",
                self.chains
            )));
        }
        if self.steps < 100 {
            return Err(ValueError(format!(
                "`bayes.steps` must be at least 100, got {}",
                self.steps
            )));
        }
        let b = self.burn_in();
        if b >= self.steps || self.steps - b < 20 {
            return Err(ValueError(format!(
                "`bayes.burn_in` = {b} must leave at least 20 of the {} steps after it",
                self.steps
            )));
        }
        if self.sobol_samples < 64 {
            return Err(ValueError(format!(
                "`bayes.sobol_samples` must be at least 64, got {}",
                self.sobol_samples
            )));
        }
        // The Sobol indices' base samples are one Sobol design of N points in 2n dimensions.
        if let Err(e) = check_sobol(self.sobol_samples, 2 * n) {
            let fix = match e {
                DesignError::SobolPoints { .. } => {
                    format!("set `bayes.sobol_samples` to at most {SOBOL_MAX_POINTS}")
                }
                DesignError::SobolDims { .. } => format!(
                    "the base samples take 2 dimensions per parameter: calibrate at most {} parameters at once",
                    SOBOL_MAX_DIMS / 2
                ),
            };
            return Err(ValueError(format!(
                "`bayes.sobol_samples` = {} for {n} parameters: {e}; {fix}",
                self.sobol_samples
            )));
        }
        Ok(())
    }
}

/// Whether and how the likelihood's terms carry a model-discrepancy sd δ_k ~ half-normal(τ_k).
///
/// A fixed τ only widens the posterior by a chosen amount (one residual per term cannot learn
/// it), and it hides the misfit that the bound and shift warnings would otherwise show; so the
/// default is none unless the posterior predictive check without it says the model cannot fit
/// a term.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Discrepancy {
    /// No discrepancy term: the stated σ_k alone.
    Off,
    /// None at first; a term that the predictive check of that posterior puts outside gets one,
    /// τ_k set from its misfit (the distance of the observation from the simulated median), and
    /// the posterior is drawn again. Needs `bayes.ppc` > 0 (without a check: off).
    Auto,
    /// Every term, with the stated `*_discrepancy` τ_k (a prior judgement of the model error).
    Fixed,
}

impl<'de> Deserialize<'de> for Discrepancy {
    /// "off", "auto" or "fixed"; `false` and `true` are read as "off" and "fixed" (the meaning
    /// of the boolean key of earlier files).
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Bool(bool),
            Word(String),
        }
        match Raw::deserialize(d)? {
            Raw::Bool(false) => Ok(Discrepancy::Off),
            Raw::Bool(true) => Ok(Discrepancy::Fixed),
            Raw::Word(w) => match w.as_str() {
                "off" => Ok(Discrepancy::Off),
                "auto" => Ok(Discrepancy::Auto),
                "fixed" => Ok(Discrepancy::Fixed),
                _ => Err(serde::de::Error::custom(format!(
                    "`discrepancy` = \"{w}\": use \"off\", \"auto\" (the default: on only for a term the predictive check flags) or \"fixed\" (every term, with the `*_discrepancy` scales)"
                ))),
            },
        }
    }
}

/// The `[likelihood]` section: the noise model. σ: the stated sd of each observation;
/// `discrepancy`: whether a term carries a model-discrepancy sd δ_k ([`Discrepancy`]);
/// `*_discrepancy`: the scale τ_k of its half-normal prior under `discrepancy = "fixed"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LikelihoodCfg {
    pub area_sigma: f64,
    pub runout_sigma_m: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub volume_sigma: Option<f64>,
    pub flow_volume_sigma: f64,
    /// σ of each front position (m along the thalweg). Default 20.
    pub front_sigma_m: f64,
    /// Which terms carry a model-discrepancy sd δ_k. Default "auto".
    pub discrepancy: Discrepancy,
    /// τ of the area term (soft-CSI deficit) under "fixed". Default 0.1.
    pub area_discrepancy: f64,
    /// τ of the runout term (m). Default 50.
    pub runout_discrepancy_m: f64,
    /// τ of the deposit-volume term (ln units). Default 0.2.
    pub volume_discrepancy: f64,
    /// τ of each flow-volume term (ln units). Default 0.2.
    pub flow_volume_discrepancy: f64,
    /// τ of each front-position term (m) under "fixed". Default 50.
    pub front_discrepancy_m: f64,
    /// τ of each point's peak-speed term (m/s) under "fixed". Default 5.
    pub speed_discrepancy_m_s: f64,
    /// τ of each point's arrival-time term (s) under "fixed". Default 10.
    pub arrival_discrepancy_s: f64,
    /// Positional sd of the observed outline (m): sets the area term's target. Default 0.
    pub outline_sd_m: f64,
    /// The terms to use, by name ("area", "runout", "volume", "flow_volume_60s", ...):
    /// leaves the others out, e.g. to see what one observation adds. Default: every term the
    /// site observes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub terms: Option<Vec<String>>,
}

impl Default for LikelihoodCfg {
    fn default() -> Self {
        Self {
            area_sigma: 0.05,
            runout_sigma_m: 25.0,
            volume_sigma: None,
            flow_volume_sigma: 0.1,
            front_sigma_m: 20.0,
            discrepancy: Discrepancy::Auto,
            area_discrepancy: 0.1,
            runout_discrepancy_m: 50.0,
            volume_discrepancy: 0.2,
            flow_volume_discrepancy: 0.2,
            front_discrepancy_m: 50.0,
            speed_discrepancy_m_s: 5.0,
            arrival_discrepancy_s: 10.0,
            outline_sd_m: 0.0,
            terms: None,
        }
    }
}

impl LikelihoodCfg {
    /// Checks that every σ and τ is a positive finite number and the outline sd a finite one
    /// ≥ 0; the message names the key.
    pub fn validate(&self) -> Result<(), ValueError> {
        let pos = |k: &str, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(ValueError(format!(
                    "`likelihood.{k}` must be a positive finite number, got {v}"
                )))
            }
        };
        pos("area_sigma", self.area_sigma)?;
        pos("runout_sigma_m", self.runout_sigma_m)?;
        pos("flow_volume_sigma", self.flow_volume_sigma)?;
        pos("front_sigma_m", self.front_sigma_m)?;
        if let Some(v) = self.volume_sigma {
            pos("volume_sigma", v)?;
        }
        pos("area_discrepancy", self.area_discrepancy)?;
        pos("runout_discrepancy_m", self.runout_discrepancy_m)?;
        pos("volume_discrepancy", self.volume_discrepancy)?;
        pos("flow_volume_discrepancy", self.flow_volume_discrepancy)?;
        pos("front_discrepancy_m", self.front_discrepancy_m)?;
        pos("speed_discrepancy_m_s", self.speed_discrepancy_m_s)?;
        pos("arrival_discrepancy_s", self.arrival_discrepancy_s)?;
        if !(self.outline_sd_m >= 0.0 && self.outline_sd_m.is_finite()) {
            return Err(ValueError(format!(
                "`likelihood.outline_sd_m` must be a finite number ≥ 0 (m), got {}",
                self.outline_sd_m
            )));
        }
        if self.terms.as_ref().is_some_and(|t| t.is_empty()) {
            return Err(ValueError(
                "`likelihood.terms` is empty: name at least one term, or leave the key out to use every observation".into(),
            ));
        }
        Ok(())
    }
}
