//! Calibration of scene parameters against a site's observations (`granava calibrate`): the
//! deterministic part — an optimiser (Nelder–Mead or particle swarm, from argmin) minimising
//! a [`metrics::Objective`] of the simulated outcome against the observed one.
//!
//! A calibration file names a site (which names its scene), the free parameters by their
//! dotted scene names with bounds, the objective weights and the optimiser:
//!
//! ```toml
//! site = "../observations/gongen-dry-twin/site.toml"   # relative to this file
//!
//! [[parameter]]
//! name = "friction.phi_prime"     # any numeric scene value, by its dotted name
//! min = 0.02
//! max = 0.1
//! start = 0.07                    # optional; default: the middle of [min, max]
//!
//! [objective]                     # metrics::Objective; every weight optional
//! area = 1.0                      # weight of 1 − CSI (soft CSI by default)
//! soft_area = true
//! runout = 1.0                    # weight of |Δs| / runout_scale_m
//! runout_scale_m = 100.0
//! volume = 1.0                    # weight of the volume log distance
//! d2pc = 0.0
//!
//! [soft]                          # the soft threshold of the soft CSI (optional)
//! width = 0.1                     # logistic width: ln units on the log scale
//! scale = "log"                   # or "linear" (width in the units of the field)
//!
//! [optimiser]
//! method = "nelder_mead"          # or "particle_swarm"
//! max_evaluations = 80            # simulations, in all
//! seed = 1                        # particle swarm only
//! particles = 8                   # particle swarm only
//! tolerance = 1e-4                # Nelder–Mead: stop when the simplex costs' SD is below it
//! ```
//!
//! **Bounds.** Nelder–Mead works on unbounded coordinates z with x = min + (max − min)·σ(z)
//! (σ the logistic function), so every simulated parameter lies strictly inside its bounds;
//! the particle swarm works on u ∈ [0, 1] with x = min + (max − min)·u (argmin clamps the
//! particles to the box).
//!
//! **Failures.** A run that fails (the solver diverges, or the outcome lacks a weighted
//! term, e.g. it reaches no thalweg cell) costs [`FAILED_PENALTY`] and is recorded as failed
//! in the trace; the search goes on.
//!
//! **Trace.** Every evaluation is appended to `trace.csv` and flushed as soon as it is done,
//! so an interrupted calibration leaves a usable trace.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;
use argmin::solver::particleswarm::ParticleSwarm;
use serde::{Deserialize, Serialize};

pub mod bayes;

use crate::config::{self, ConfigError};
use crate::io::{self, IoError};
use crate::metrics::{
    self, MetricReport, Objective, SoftScale, SoftThreshold, VolumeRange, soft_confusion,
};
use crate::plot::{self, MapLayer, Overlay};
use crate::sampling::Dist;
use crate::site::{AffectedField, Site, SiteError, Volume};
use crate::solver::{self, RunOptions};
use crate::terrain::{GridGeom, Raster};
use bayes::{BayesCfg, LikelihoodCfg, Prior};

/// Objective value given to a failed evaluation: large, finite, far above any real J.
pub const FAILED_PENALTY: f64 = 1.0e6;

/// An error of a calibration file or of a calibration; messages name the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    #[error("{path}: {msg}")]
    Invalid { path: PathBuf, msg: String },
    #[error("{path}: {source}")]
    Toml {
        path: PathBuf,
        source: Box<toml::de::Error>,
    },
    #[error("{path}: `site`: {source}")]
    Site {
        path: PathBuf,
        source: Box<SiteError>,
    },
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(transparent)]
    Plot(#[from] plot::PlotError),
    #[error("optimiser: {0}")]
    Optimiser(String),
}

fn invalid(path: &Path, msg: impl Into<String>) -> CalibError {
    CalibError::Invalid {
        path: path.to_path_buf(),
        msg: msg.into(),
    }
}

// ------------------------------------------------------------------------------------------
// The file
// ------------------------------------------------------------------------------------------

/// A calibration file (see the module documentation).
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
    /// The Bayesian calibration (`crate::bayes`); its presence turns it on.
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

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    NelderMead,
    ParticleSwarm,
}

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

/// A checked free parameter.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Parameter {
    pub name: String,
    pub min: f64,
    pub max: f64,
    pub start: f64,
    /// The prior, truncated to [min, max].
    pub prior: Prior,
}

impl Parameter {
    /// Fraction u ∈ [0, 1] of the range → value.
    pub fn from_unit(&self, u: f64) -> f64 {
        self.min + (self.max - self.min) * u.clamp(0.0, 1.0)
    }
    /// Value → fraction of the range.
    pub fn to_unit(&self, x: f64) -> f64 {
        ((x - self.min) / (self.max - self.min)).clamp(0.0, 1.0)
    }
}

/// ln(u / (1 − u)), u kept away from 0 and 1.
fn logit(u: f64) -> f64 {
    let u = u.clamp(1e-9, 1.0 - 1e-9);
    (u / (1.0 - u)).ln()
}

// ------------------------------------------------------------------------------------------
// Loading and validation
// ------------------------------------------------------------------------------------------

/// A checked calibration: site loaded, parameters proven to exist and their bounds accepted
/// by the scene.
#[derive(Clone, Debug)]
pub struct Calibration {
    /// The calibration file.
    pub path: PathBuf,
    /// The file as written, the site path made absolute.
    pub file: CalibFile,
    pub site: Site,
    pub params: Vec<Parameter>,
    pub soft: SoftThreshold,
    obs_mask: Option<Vec<bool>>,
    /// Observed runout along the thalweg (m): the furthest projected runout point.
    pub obs_runout_m: Option<f64>,
    pub obs_volume: Option<VolumeRange>,
    /// Whether the file has an `[optimiser]` section (see `crate::bayes` for the rule).
    pub has_optimiser: bool,
    /// The site's scene, read once: each evaluation is a variant of it.
    pub base: config::SceneBase,
}

fn overrides_for(params: &[Parameter], x: &[f64]) -> Vec<(String, toml::Value)> {
    params
        .iter()
        .zip(x)
        .map(|(p, v)| (p.name.clone(), toml::Value::Float(*v)))
        .collect()
}

fn scene_err(e: ConfigError) -> String {
    e.to_string()
}

impl Calibration {
    /// Reads and checks a calibration file.
    pub fn load(path: &Path) -> Result<Self, CalibError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            invalid(
                path,
                format!("cannot read the calibration file: {e}; check the path"),
            )
        })?;
        let mut file: CalibFile = toml::from_str(&text).map_err(|e| CalibError::Toml {
            path: path.to_path_buf(),
            source: Box::new(e),
        })?;
        let has_optimiser = text
            .parse::<toml::Table>()
            .is_ok_and(|t| t.contains_key("optimiser"));
        let base = path.parent().unwrap_or(Path::new("."));
        file.site = config::abs(base, &file.site);
        if !file.site.is_file() {
            return Err(invalid(
                path,
                format!(
                    "`site`: {} is not a file; give the path of a site.toml (relative to this file)",
                    file.site.display()
                ),
            ));
        }
        let (site, scene_file, scene) =
            Site::load_with_scene(&file.site).map_err(|e| CalibError::Site {
                path: path.to_path_buf(),
                source: Box::new(e),
            })?;

        // Optimiser settings.
        let o = &file.optimiser;
        if file.parameter.is_empty() {
            return Err(invalid(
                path,
                "no free parameter: add at least one [[parameter]] with name, min and max",
            ));
        }
        let n = file.parameter.len();
        let least = match o.method {
            Method::NelderMead => n + 1,
            Method::ParticleSwarm => o.particles,
        };
        if o.method == Method::ParticleSwarm && o.particles < 2 {
            return Err(invalid(
                path,
                format!(
                    "`optimiser.particles` must be at least 2, got {}",
                    o.particles
                ),
            ));
        }
        if o.max_evaluations < least.max(1) {
            return Err(invalid(
                path,
                format!(
                    "`optimiser.max_evaluations` = {} is too small: the first {} need {least} simulations",
                    o.max_evaluations,
                    match o.method {
                        Method::NelderMead => "simplex",
                        Method::ParticleSwarm => "swarm",
                    }
                ),
            ));
        }
        if !(o.tolerance.is_finite() && o.tolerance >= 0.0) {
            return Err(invalid(
                path,
                format!(
                    "`optimiser.tolerance` must be a finite number ≥ 0, got {}",
                    o.tolerance
                ),
            ));
        }
        file.objective
            .validate()
            .map_err(|e| invalid(path, e.to_string()))?;

        // Parameters: names, bounds, start.
        let scene_path = site.scene_path.clone();
        let mut params = Vec::with_capacity(n);
        for (k, p) in file.parameter.iter().enumerate() {
            let key = format!("parameter[{k}] `{}`", p.name);
            if p.name.trim().is_empty() || p.name.split('.').any(|s| s.trim().is_empty()) {
                return Err(invalid(
                    path,
                    format!(
                        "parameter[{k}]: `name` = {:?} is not a dotted scene name like friction.phi_prime",
                        p.name
                    ),
                ));
            }
            if params.iter().any(|q: &Parameter| q.name == p.name) {
                return Err(invalid(path, format!("{key} is given twice")));
            }
            if !(p.min.is_finite() && p.max.is_finite()) {
                return Err(invalid(
                    path,
                    format!(
                        "{key}: bounds must be finite numbers, got min = {}, max = {}",
                        p.min, p.max
                    ),
                ));
            }
            if !(p.min < p.max) {
                return Err(invalid(
                    path,
                    format!(
                        "{key}: min must be less than max, got min = {}, max = {}",
                        p.min, p.max
                    ),
                ));
            }
            let start = p.start.unwrap_or(0.5 * (p.min + p.max));
            if !(start.is_finite() && start >= p.min && start <= p.max) {
                return Err(invalid(
                    path,
                    format!(
                        "{key}: start = {start} must lie within [min, max] = [{}, {}]",
                        p.min, p.max
                    ),
                ));
            }
            // The name must exist in the scene and take a number; each bound must be a value
            // the scene accepts.
            for (which, v) in [("min", p.min), ("max", p.max)] {
                let ov = [(p.name.clone(), toml::Value::Float(v))];
                let sf = config::read_scene_file(&scene_path, &ov).map_err(|e| {
                    invalid(
                        path,
                        format!(
                            "{key}: the scene does not accept this parameter (is the name right, and is it a number?): {}",
                            scene_err(e)
                        ),
                    )
                })?;
                let sc = sf.resolve(&scene_path).map_err(|e| {
                    invalid(
                        path,
                        format!(
                            "{key}: {which} = {v} is outside the physical range the scene accepts: {}",
                            scene_err(e)
                        ),
                    )
                })?;
                if !sc.dem.geom.same_grid(&scene.dem.geom) {
                    return Err(invalid(
                        path,
                        format!(
                            "{key}: {which} = {v} changes the scene's grid; the site's observations lie on the scene's own grid, so terrain values cannot be calibrated"
                        ),
                    ));
                }
            }
            let prior = Prior::new(p.prior, p.min, p.max)
                .map_err(|e| invalid(path, format!("{key}: `prior`: {e}")))?;
            params.push(Parameter {
                name: p.name.clone(),
                min: p.min,
                max: p.max,
                start,
                prior,
            });
        }

        // Observations and the weighted terms.
        let obs_mask = site.affected_mask();
        let obs_runout_m = match &scene.thalweg {
            Some(line) => site
                .runout_points
                .iter()
                .filter_map(|&(x, y)| metrics::project_runout_point(line, x, y))
                .map(|p| p.s_m)
                .reduce(f64::max),
            None => None,
        };
        let obs_volume = match site.deposit_volume {
            None => None,
            Some(Volume::Range { min_m3, max_m3 }) => VolumeRange::new(min_m3, max_m3).ok(),
            Some(Volume::Value { value_m3, sigma_m3 }) => {
                let lo = (value_m3 - sigma_m3).max(value_m3 * 1e-3);
                VolumeRange::new(lo, value_m3 + sigma_m3).ok()
            }
        };
        if !has_optimiser && file.bayes.is_some() {
            // Bayesian calibration alone: the objective only fills the trace's `objective`
            // column, so the terms the site does not observe are left out of it.
            let obj = &mut file.objective;
            if obs_mask.is_none() {
                obj.area = 0.0;
                obj.d2pc = 0.0;
            }
            if obs_runout_m.is_none() {
                obj.runout = 0.0;
            }
            if obs_volume.is_none() {
                obj.volume = 0.0;
            }
        }
        if let Some(b) = &file.bayes {
            b.validate(n).map_err(|e| invalid(path, e))?;
            file.likelihood.validate().map_err(|e| invalid(path, e))?;
        }
        let obj = &file.objective;
        if (obj.area > 0.0 || obj.d2pc > 0.0) && obs_mask.is_none() {
            return Err(invalid(
                path,
                "`objective.area` (or `d2pc`) is weighted but the site has no `affected` outline; set `objective.area = 0.0` and `objective.d2pc = 0.0`",
            ));
        }
        if obj.runout > 0.0 && obs_runout_m.is_none() {
            return Err(invalid(
                path,
                "`objective.runout` is weighted but the site has no runout point on a thalweg (`runout_points`, and a thalweg in the scene); set `objective.runout = 0.0`",
            ));
        }
        if obj.volume > 0.0 && obs_volume.is_none() {
            return Err(invalid(
                path,
                "`objective.volume` is weighted but the site has no usable `deposit_volume`; set `objective.volume = 0.0`",
            ));
        }
        let thr = site.affected_by.threshold;
        let soft = SoftThreshold {
            threshold: thr,
            width: file.soft.width,
            scale: file.soft.scale,
        };
        soft.validate()
            .map_err(|e| invalid(path, format!("`soft`: {e}")))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            params,
            soft,
            obs_mask,
            obs_runout_m,
            obs_volume,
            has_optimiser,
            base: config::SceneBase {
                path: site.scene_path.clone(),
                file: scene_file,
                scene,
            },
            site,
        })
    }

    /// The calibration with every default written out (paths absolute), as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(&self.file)
            .unwrap_or_else(|e| format!("# could not serialise the calibration: {e}\n"))
    }

    /// Runs the scene with the parameters `x` (in the order of `params`) and measures it.
    pub fn evaluate(&self, x: &[f64]) -> Result<Measured, String> {
        let ov = overrides_for(&self.params, x);
        let (_, scene) = self.base.variant(&ov).map_err(|e| e.to_string())?;
        if !scene.dem.geom.same_grid(&self.site.geom) {
            return Err("the parameters change the scene's grid".into());
        }
        let out =
            solver::run(&scene, &RunOptions::default(), &mut ()).map_err(|e| e.to_string())?;
        let field = match self.site.affected_by.field {
            AffectedField::PeakPressureKpa => &out.peak_pressure_kpa,
            AffectedField::PeakDepthM => &out.peak_depth,
            AffectedField::PeakSpeedMS => &out.peak_speed,
        };
        let finite: Vec<bool> = scene.dem.data.iter().map(|z| z.is_finite()).collect();
        let sim: Vec<bool> = field
            .iter()
            .zip(&finite)
            .map(|(v, f)| *f && self.soft.hard(*v))
            .collect();
        let dom = &self.site.domain;
        let all_false = vec![false; sim.len()];
        let obs = self.obs_mask.as_deref().unwrap_or(&all_false);
        let mut rep = MetricReport::from_masks(&sim, obs, dom, scene.dem.geom.cell_area())
            .map_err(|e| e.to_string())?;
        if self.obs_mask.is_some() {
            let m: Vec<f64> = field
                .iter()
                .zip(&finite)
                .map(|(v, f)| if *f { self.soft.membership(*v) } else { 0.0 })
                .collect();
            rep = rep.with_soft(&soft_confusion(&m, obs, dom));
        }
        if let Some(o) = self.obs_runout_m {
            let s = scene
                .thalweg_s
                .as_deref()
                .and_then(|s| metrics::runout_along_thalweg_m(s, &sim));
            rep = rep.with_runout(s, o);
        }
        if let Some(r) = &self.obs_volume {
            let v = out.budget.deposited_m3 + out.budget.flowing_m3;
            rep = rep.with_volume(v, r).map_err(|e| e.to_string())?;
        }
        let rep = rep
            .with_objective(&self.file.objective)
            .map_err(|e| e.to_string())?;
        // TP 1, FP 2, FN 3 on the domain; NaN elsewhere.
        let classes = sim
            .iter()
            .zip(obs)
            .zip(dom)
            .map(|((s, o), d)| match (*d, *s, *o) {
                (true, true, true) => 1.0,
                (true, true, false) => 2.0,
                (true, false, true) => 3.0,
                _ => f64::NAN,
            })
            .collect();
        let flow_volumes_m3 = self
            .site
            .flow_volumes
            .iter()
            .map(|fv| volume_at(&out.series, fv.t_s))
            .collect();
        Ok(Measured {
            objective: rep.objective.unwrap_or(FAILED_PENALTY),
            report: rep,
            classes,
            flow_volumes_m3,
        })
    }
}

/// What one successful evaluation measured.
#[derive(Clone, Debug)]
pub struct Measured {
    pub objective: f64,
    pub report: MetricReport,
    /// Per cell: 1 TP, 2 FP, 3 FN, NaN for TN and outside the domain.
    pub classes: Vec<f64>,
    /// Simulated volume (flowing + deposited, m³) at each of the site's `flow_volumes` times.
    pub flow_volumes_m3: Vec<f64>,
}

/// Volume of the avalanche (flowing + deposited) at `t_s`, linear between the recorded rows;
/// the last row's volume once the run has stopped before `t_s`.
pub fn volume_at(series: &[solver::SeriesRow], t_s: f64) -> f64 {
    let v = |r: &solver::SeriesRow| r.flowing_volume_m3 + r.deposited_volume_m3;
    match series.iter().position(|r| r.t_s >= t_s) {
        None => series.last().map_or(0.0, v),
        Some(0) => v(&series[0]),
        Some(k) => {
            let (a, b) = (&series[k - 1], &series[k]);
            let w = if b.t_s > a.t_s {
                (t_s - a.t_s) / (b.t_s - a.t_s)
            } else {
                1.0
            };
            v(a) + w * (v(b) - v(a))
        }
    }
}

/// One evaluation of the trace.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// 0-based, in the order the optimiser asked for them.
    pub index: usize,
    pub params: Vec<f64>,
    /// `None` for a failed evaluation.
    pub report: Option<MetricReport>,
    /// J, or [`FAILED_PENALTY`] for a failed evaluation.
    pub objective: f64,
    pub wall_s: f64,
    /// "ok" or "failed: <why>".
    pub status: String,
    /// Which stage asked for it: "optimiser", "design", "active" or "rerun".
    pub phase: &'static str,
    /// Simulated volumes at the site's `flow_volumes` times (empty when failed).
    pub flow_volumes_m3: Vec<f64>,
    /// Log-likelihood of the Bayesian calibration's noise model, when it is configured.
    pub log_likelihood: Option<f64>,
}

impl Evaluation {
    pub fn ok(&self) -> bool {
        self.report.is_some()
    }
}

// ------------------------------------------------------------------------------------------
// The optimisation
// ------------------------------------------------------------------------------------------

/// How the optimiser's coordinates map to parameter values.
#[derive(Clone, Copy, Debug)]
enum Transform {
    /// x = min + (max − min)·σ(z), z ∈ ℝ.
    Logistic,
    /// x = min + (max − min)·u, u ∈ [0, 1].
    Unit,
}

struct Shared {
    next: usize,
    exhausted: bool,
    trace: csv::Writer<File>,
    trace_error: Option<String>,
    evals: Vec<Evaluation>,
    best: Option<(usize, Measured)>,
}

#[derive(Clone, Copy)]
struct Cost<'a> {
    cal: &'a Calibration,
    transform: Transform,
    budget: usize,
    shared: &'a Mutex<Shared>,
    progress: &'a (dyn Fn(&Evaluation, f64) + Sync),
}

const BUDGET_MSG: &str = "evaluation budget reached";

/// Nelder–Mead restarts at most this many times from the best point (with a simplex half as
/// large each time) while a restart still improves the objective by more than the tolerance.
pub const MAX_RESTARTS: usize = 3;

impl Cost<'_> {
    fn values(&self, c: &[f64]) -> Vec<f64> {
        self.cal
            .params
            .iter()
            .zip(c)
            .map(|(p, &v)| match self.transform {
                Transform::Logistic => p.from_unit(metrics::logistic(v)),
                Transform::Unit => p.from_unit(v),
            })
            .collect()
    }
}

impl CostFunction for Cost<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, c: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let index = {
            let mut s = self.shared.lock().map_err(|_| anyhow::anyhow!("lock"))?;
            if s.next >= self.budget {
                s.exhausted = true;
                return Err(anyhow::anyhow!(BUDGET_MSG));
            }
            s.next += 1;
            s.next - 1
        };
        let x = self.values(c);
        let t0 = Instant::now();
        let res = self.cal.evaluate(&x);
        let wall_s = t0.elapsed().as_secs_f64();
        let flow_volumes_m3 = res
            .as_ref()
            .map(|m| m.flow_volumes_m3.clone())
            .unwrap_or_default();
        let (objective, report, status, measured) = match res {
            Ok(m) => (
                m.objective,
                Some(m.report.clone()),
                "ok".to_string(),
                Some(m),
            ),
            Err(e) => (FAILED_PENALTY, None, format!("failed: {e}"), None),
        };
        let ev = Evaluation {
            index,
            params: x,
            report,
            objective,
            wall_s,
            status,
            phase: "optimiser",
            flow_volumes_m3,
            log_likelihood: None,
        };
        let best = {
            let mut s = self.shared.lock().map_err(|_| anyhow::anyhow!("lock"))?;
            if let Err(e) = write_trace_row(&mut s.trace, &ev)
                && s.trace_error.is_none()
            {
                s.trace_error = Some(e.to_string());
            }
            if let Some(m) = measured
                && s.best
                    .as_ref()
                    .is_none_or(|(_, b)| m.objective < b.objective)
            {
                s.best = Some((index, m));
            }
            s.evals.push(ev.clone());
            s.best.as_ref().map_or(FAILED_PENALTY, |(_, b)| b.objective)
        };
        (self.progress)(&ev, best);
        Ok(objective)
    }
}

/// The header of `trace.csv`.
pub fn trace_header(params: &[Parameter]) -> Vec<String> {
    let mut h = vec!["index".to_string()];
    h.extend(params.iter().map(|p| p.name.clone()));
    for k in [
        "objective",
        "soft_csi",
        "csi",
        "tpr",
        "fpr",
        "hss",
        "d2pc",
        "foc",
        "sim_runout_m",
        "runout_difference_m",
        "sim_volume_m3",
        "volume_log_distance",
        "wall_s",
        "status",
        "phase",
        "log_likelihood",
    ] {
        h.push(k.to_string());
    }
    h
}

/// One row of `trace.csv`, flushed.
pub fn write_trace_row<W: std::io::Write>(
    w: &mut csv::Writer<W>,
    e: &Evaluation,
) -> Result<(), csv::Error> {
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v}"));
    let mut row = vec![e.index.to_string()];
    row.extend(e.params.iter().map(|v| format!("{v}")));
    row.push(format!("{}", e.objective));
    match &e.report {
        Some(r) => {
            row.push(opt(r.soft_csi));
            for v in [r.csi, r.tpr, r.fpr, r.hss, r.d2pc] {
                row.push(format!("{v}"));
            }
            row.push(opt(r.foc));
            row.push(opt(r.sim_runout_m));
            row.push(opt(r.runout_difference_m));
            row.push(opt(r.sim_volume_m3));
            row.push(opt(r.volume_log_distance));
        }
        None => row.extend(std::iter::repeat_n(String::new(), 11)),
    }
    row.push(format!("{:.4}", e.wall_s));
    row.push(e.status.replace(['\n', '\r'], " "));
    row.push(e.phase.to_string());
    row.push(opt(e.log_likelihood));
    w.write_record(&row)?;
    w.flush()?;
    Ok(())
}

/// The result of a calibration.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub evaluations: Vec<Evaluation>,
    /// Index (into `evaluations`) and measurement of the best successful evaluation.
    pub best: Option<(usize, Measured)>,
    /// Why the optimiser stopped.
    pub stop: String,
    pub wall_s: f64,
    pub geom: GridGeom,
    /// What produced it, for the report ("NelderMead", "Bayesian (...)").
    pub method: String,
}

impl Outcome {
    /// The best evaluation, if any succeeded.
    pub fn best_evaluation(&self) -> Option<&Evaluation> {
        let (i, _) = self.best.as_ref()?;
        self.evaluations.iter().find(|e| e.index == *i)
    }
}

impl Calibration {
    /// Runs the optimiser; the trace is written to `trace_path` as it goes. `progress` is
    /// called after every evaluation with it and the best objective so far.
    pub fn run(
        &self,
        trace_path: &Path,
        max_evaluations: Option<usize>,
        progress: &(dyn Fn(&Evaluation, f64) + Sync),
    ) -> Result<Outcome, CalibError> {
        let o = &self.file.optimiser;
        let budget = max_evaluations.unwrap_or(o.max_evaluations);
        let n = self.params.len();
        let least = match o.method {
            Method::NelderMead => n + 1,
            Method::ParticleSwarm => o.particles,
        };
        if budget < least {
            return Err(invalid(
                &self.path,
                format!(
                    "--max-evaluations {budget} is too small: the optimiser's first step needs {least} simulations"
                ),
            ));
        }
        let f = File::create(trace_path).map_err(|e| IoError::Io {
            path: trace_path.to_path_buf(),
            action: "create the trace",
            source: e,
        })?;
        let mut trace = csv::Writer::from_writer(f);
        trace
            .write_record(trace_header(&self.params))
            .and_then(|_| trace.flush().map_err(csv::Error::from))
            .map_err(|e| invalid(trace_path, format!("cannot write the trace: {e}")))?;
        let shared = Mutex::new(Shared {
            next: 0,
            exhausted: false,
            trace,
            trace_error: None,
            evals: Vec::new(),
            best: None,
        });
        let t0 = Instant::now();
        let transform = match o.method {
            Method::NelderMead => Transform::Logistic,
            Method::ParticleSwarm => Transform::Unit,
        };
        let cost = Cost {
            cal: self,
            transform,
            budget,
            shared: &shared,
            progress,
        };
        let result: Result<String, argmin::core::Error> = match o.method {
            Method::NelderMead => self.nelder_mead(cost, &shared),
            Method::ParticleSwarm => {
                let lo = vec![0.0; n];
                let hi = vec![1.0; n];
                use rand::SeedableRng;
                let rng = rand::rngs::StdRng::seed_from_u64(o.seed);
                let solver = ParticleSwarm::new((lo, hi), o.particles).with_rng_generator(rng);
                let iters = budget.div_ceil(o.particles) as u64;
                Executor::new(cost, solver)
                    .configure(|st| st.max_iters(iters))
                    .run()
                    .map(|r| format!("{}", r.state().get_termination_status()))
            }
        };
        let wall_s = t0.elapsed().as_secs_f64();
        let sh = shared
            .into_inner()
            .map_err(|_| CalibError::Optimiser("an evaluation panicked".into()))?;
        let stop = match result {
            Ok(s) => s,
            Err(_) if sh.exhausted => format!("{BUDGET_MSG} ({budget} simulations)"),
            Err(e) => return Err(CalibError::Optimiser(e.to_string())),
        };
        if let Some(e) = sh.trace_error {
            return Err(invalid(trace_path, format!("cannot write the trace: {e}")));
        }
        let mut evaluations = sh.evals;
        evaluations.sort_by_key(|e| e.index);
        Ok(Outcome {
            evaluations,
            best: sh.best,
            stop,
            wall_s,
            geom: self.site.geom.clone(),
            method: format!("{:?}", o.method),
        })
    }
}

impl Calibration {
    /// Nelder–Mead in logistic coordinates, restarted from the best point while that helps.
    fn nelder_mead(
        &self,
        cost: Cost<'_>,
        shared: &Mutex<Shared>,
    ) -> Result<String, argmin::core::Error> {
        let tol = self.file.optimiser.tolerance;
        let best_of = |sh: &Mutex<Shared>| -> Option<(f64, Vec<f64>)> {
            let s = sh.lock().ok()?;
            let (i, m) = s.best.as_ref()?;
            let e = s.evals.iter().find(|e| e.index == *i)?;
            Some((m.objective, e.params.clone()))
        };
        let mut u0: Vec<f64> = self.params.iter().map(|p| p.to_unit(p.start)).collect();
        let mut step = 0.2;
        let mut restarts = 0;
        loop {
            // Simplex: the start and one vertex per parameter moved by `step` of its range
            // (towards the far side when the start is near the upper bound).
            let z0: Vec<f64> = u0.iter().map(|u| logit(*u)).collect();
            let mut simplex = vec![z0.clone()];
            for (k, u) in u0.iter().enumerate() {
                let u1 = if *u + step <= 0.95 {
                    u + step
                } else {
                    u - step
                };
                let mut z = z0.clone();
                z[k] = logit(u1);
                simplex.push(z);
            }
            let before = best_of(shared).map_or(f64::INFINITY, |b| b.0);
            let status = NelderMead::new(simplex)
                .with_sd_tolerance(tol)
                .and_then(|s| {
                    Executor::new(cost, s)
                        .configure(|st| st.max_iters(cost.budget as u64))
                        .run()
                })
                .map(|r| format!("{}", r.state().get_termination_status()))?;
            let Some((after, x)) = best_of(shared) else {
                return Ok(status);
            };
            if restarts >= MAX_RESTARTS || !(before - after > tol.max(1e-12)) {
                return Ok(if restarts == 0 {
                    status
                } else {
                    format!("{status} after {restarts} restarts")
                });
            }
            u0 = self
                .params
                .iter()
                .zip(&x)
                .map(|(p, v)| p.to_unit(*v))
                .collect();
            step *= 0.5;
            restarts += 1;
        }
    }
}

// ------------------------------------------------------------------------------------------
// Outputs
// ------------------------------------------------------------------------------------------

/// File names written into the output folder.
pub const TRACE_FILE: &str = "trace.csv";
pub const BEST_FILE: &str = "best.toml";
pub const REPORT_FILE: &str = "report.md";
pub const RESOLVED_FILE: &str = "calibration.resolved.toml";

/// `calibration.resolved.toml`: the calibration with every default filled in. Its text
/// identifies a calibration: `granava hazard` reuses a posterior only when the resolved
/// calibration beside it is this text.
pub fn resolved_toml(cal: &Calibration, version: &str) -> String {
    format!(
        "# {version}\n# resolved calibration: every default filled in, paths absolute\n{}",
        cal.to_toml()
    )
}

fn fmt_opt(v: Option<f64>, unit: &str) -> String {
    v.map_or("n/a".into(), |v| format!("{v:.4}{unit}"))
}

/// `best.toml`: the best parameters as dotted `[overrides]` (the keys `--set` takes) and as a
/// scene table `[scene]` (to paste into a scene file).
pub fn best_toml(cal: &Calibration, best: &Evaluation, version: &str) -> String {
    let mut ov = toml::Table::new();
    let mut scene = toml::Table::new();
    for (p, v) in cal.params.iter().zip(&best.params) {
        ov.insert(p.name.clone(), toml::Value::Float(*v));
        let _ = config::set_dotted(&mut scene, &p.name, toml::Value::Float(*v));
    }
    let mut root = toml::Table::new();
    let mut info = toml::Table::new();
    info.insert("evaluation".into(), toml::Value::Integer(best.index as i64));
    info.insert("objective".into(), toml::Value::Float(best.objective));
    root.insert("best".into(), toml::Value::Table(info));
    root.insert("overrides".into(), toml::Value::Table(ov));
    root.insert("scene".into(), toml::Value::Table(scene));
    let set: Vec<String> = cal
        .params
        .iter()
        .zip(&best.params)
        .map(|(p, v)| format!("--set {}={v}", p.name))
        .collect();
    format!(
        "# {version}: best parameters of the calibration {}\n\
         # [overrides]: dotted scene names and values, what `--set KEY=VALUE` takes:\n\
         #   granava run {} --out DIR {}\n\
         # [scene]: the same values as scene tables, to paste into (merge with) a scene file.\n\
         # [best]: which evaluation of trace.csv this is and its objective.\n{}",
        cal.path.display(),
        cal.site.scene_path.display(),
        set.join(" "),
        toml::to_string_pretty(&root).unwrap_or_default()
    )
}

/// Writes `best.toml`, `report.md`, `objective.png`, `best_map.png` and
/// `calibration.resolved.toml` into `out` (the trace is already there).
pub fn write_outputs(
    cal: &Calibration,
    res: &Outcome,
    out: &Path,
    version: &str,
) -> Result<(), CalibError> {
    io::write_bytes_atomic(
        &out.join(RESOLVED_FILE),
        resolved_toml(cal, version).as_bytes(),
    )?;
    let best = res.best_evaluation();
    if let Some(b) = best {
        io::write_bytes_atomic(&out.join(BEST_FILE), best_toml(cal, b, version).as_bytes())?;
    }
    io::write_bytes_atomic(
        &out.join(REPORT_FILE),
        report_md(cal, res, version).as_bytes(),
    )?;

    // Objective against evaluation index (failed runs left out) and the best so far.
    let ok: Vec<&Evaluation> = res.evaluations.iter().filter(|e| e.ok()).collect();
    if !ok.is_empty() {
        let x: Vec<f64> = ok.iter().map(|e| e.index as f64).collect();
        let y: Vec<f64> = ok.iter().map(|e| e.objective).collect();
        let mut run_min = f64::INFINITY;
        let yb: Vec<f64> = y
            .iter()
            .map(|v| {
                run_min = run_min.min(*v);
                run_min
            })
            .collect();
        let log_y = y.iter().all(|v| *v > 0.0);
        plot::xy_png(
            &out.join("objective.png"),
            &format!("calibration against {}", cal.site.name),
            "evaluation",
            "objective J",
            false,
            log_y,
            &[
                plot::Curve {
                    label: "J of each run",
                    x: &x,
                    y: &y,
                },
                plot::Curve {
                    label: "best so far",
                    x: &x,
                    y: &yb,
                },
            ],
        )?;
    }
    if let (Some((_, m)), Some(b)) = (&res.best, best) {
        let (_, scene) = cal
            .base
            .variant(&overrides_for(&cal.params, &b.params))
            .map_err(|e| invalid(&cal.path, e.to_string()))?;
        let field = Raster {
            geom: res.geom.clone(),
            data: m.classes.clone(),
        };
        let obs: Vec<_> = cal.site.affected.clone().unwrap_or_default();
        let overlays = [Overlay {
            polygons: &obs,
            lines: &[],
            points: &cal.site.runout_points,
            color: (20, 20, 20),
            label: "observed",
        }];
        let names: Vec<String> = cal
            .params
            .iter()
            .zip(&b.params)
            .map(|(p, v)| format!("{} = {v:.4}", p.name))
            .collect();
        plot::map_png(
            &out.join("best_map.png"),
            &format!("best run: {}", names.join(", ")),
            &scene.dem,
            &MapLayer {
                field: &field,
                label: "1 TP (hit), 2 FP (false alarm), 3 FN (miss)",
                log_scale: false,
                min_visible: 0.5,
            },
            &overlays,
            &[],
        )?;
    }
    Ok(())
}

fn report_md(cal: &Calibration, res: &Outcome, version: &str) -> String {
    let mut s = String::new();
    let failed = res.evaluations.iter().filter(|e| !e.ok()).count();
    s.push_str(&format!("# Calibration: {}\n\n", cal.site.name));
    s.push_str(&format!(
        "- calibration file: `{}`\n- site: `{}`\n- scene: `{}`\n- method: {}; stopped: {}\n- simulations: {} ({} failed)\n- wall time: {:.1} s\n- {version}\n\n",
        cal.path.display(),
        cal.site.path.display(),
        cal.site.scene_path.display(),
        res.method,
        res.stop,
        res.evaluations.len(),
        failed,
        res.wall_s
    ));
    match res.best_evaluation() {
        None => s.push_str("No simulation succeeded: no best parameters.\n"),
        Some(b) => {
            s.push_str(&format!(
                "## Best parameters (evaluation {})\n\n| parameter | value | min | max | start |\n|---|---|---|---|---|\n",
                b.index
            ));
            for (p, v) in cal.params.iter().zip(&b.params) {
                s.push_str(&format!(
                    "| `{}` | {v:.6} | {} | {} | {} |\n",
                    p.name, p.min, p.max, p.start
                ));
            }
            if let Some(r) = &b.report {
                s.push_str(&format!(
                    "\n## Metrics of the best run\n\n| metric | value |\n|---|---|\n| objective J | {:.6} |\n| soft CSI | {} |\n| CSI | {:.4} |\n| TPR | {:.4} |\n| FPR | {:.4} |\n| HSS | {:.4} |\n| D2PC | {:.4} |\n| FoC | {} |\n| simulated runout (m) | {} |\n| observed runout (m) | {} |\n| runout difference (m) | {} |\n| simulated volume (m³) | {} |\n| volume log distance | {} |\n",
                    b.objective,
                    fmt_opt(r.soft_csi, ""),
                    r.csi,
                    r.tpr,
                    r.fpr,
                    r.hss,
                    r.d2pc,
                    fmt_opt(r.foc, ""),
                    fmt_opt(r.sim_runout_m, ""),
                    fmt_opt(r.obs_runout_m, ""),
                    fmt_opt(r.runout_difference_m, ""),
                    fmt_opt(r.sim_volume_m3, ""),
                    fmt_opt(r.volume_log_distance, ""),
                ));
            }
            s.push_str(&format!(
                "\nObjective weights: {:?}\n\nFiles: `trace.csv` (every evaluation), `best.toml`, `objective.png`, `best_map.png`, `calibration.resolved.toml`.\n",
                cal.file.objective
            ));
        }
    }
    s
}
