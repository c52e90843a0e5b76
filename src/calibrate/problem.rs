//! The calibration problem: the checked parameters and their priors, the one logit/logistic
//! transform, the evaluation of a parameter vector (a variant of the site's scene, one solver
//! run, its metrics against the observations) and the trace of evaluations.

use std::fs::File;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::CalibError;
use super::file::{CalibFile, ValueError};
use crate::config;
use crate::io::IoError;
use crate::metrics::{self, MetricReport, SoftThreshold, VolumeRange, soft_confusion};
use crate::sampling::Dist;
use crate::site::{AffectedField, Site};
use crate::solver::{self, RunOptions};
use crate::terrain::GridGeom;

/// Objective value given to a failed evaluation: large, finite, far above any real J.
pub const FAILED_PENALTY: f64 = 1.0e6;

// ------------------------------------------------------------------------------------------
// Parameters
// ------------------------------------------------------------------------------------------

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
/// The clamp of [`logit`] for Nelder–Mead's starting simplex.
pub const LOGIT_EPS_OPTIMISER: f64 = 1e-9;
/// The clamp of [`logit`] for the MCMC's starting points.
pub const LOGIT_EPS_MCMC: f64 = 1e-12;

/// ln(u / (1 − u)), u kept within [eps, 1 − eps]. The clamp is an argument because the
/// optimiser and the MCMC have always used different ones, and a start on a bound (u = 0 or
/// 1) is mapped by the clamp: one value for both would move their results.
pub fn logit(u: f64, eps: f64) -> f64 {
    let u = u.clamp(eps, 1.0 - eps);
    (u / (1.0 - u)).ln()
}

/// The logistic function σ(z) = 1 / (1 + e^−z), the inverse of [`logit`] (the soft CSI's).
pub fn logistic(z: f64) -> f64 {
    metrics::logistic(z)
}

/// A prior truncated to [min, max].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Prior {
    pub dist: Dist,
    pub min: f64,
    pub max: f64,
    cdf_lo: f64,
    mass: f64,
}

impl Prior {
    /// `dist` (default uniform on [min, max]) truncated to [min, max]; it must have mass there.
    pub fn new(dist: Option<Dist>, min: f64, max: f64) -> Result<Prior, ValueError> {
        let dist = dist.unwrap_or(Dist::Uniform { min, max });
        dist.validate().map_err(|e| ValueError(e.to_string()))?;
        let cdf_lo = dist.cdf(min);
        let mass = dist.cdf(max) - cdf_lo;
        if !(mass > 1e-6) {
            let (a, b) = dist.support();
            return Err(ValueError(format!(
                "{dist:?} has no probability within the bounds [min, max] = [{min}, {max}] (its mass there is {mass:.2e}; its support is [{a}, {b}]): put the prior inside the bounds"
            )));
        }
        Ok(Prior {
            dist,
            min,
            max,
            cdf_lo,
            mass,
        })
    }
    /// ln density of the truncated prior; −∞ outside [min, max].
    pub fn ln_pdf(&self, x: f64) -> f64 {
        if !(x >= self.min && x <= self.max) {
            return f64::NEG_INFINITY;
        }
        self.dist.ln_pdf(x) - self.mass.ln()
    }
    /// The quantile function of the truncated prior.
    pub fn quantile(&self, u: f64) -> f64 {
        self.dist
            .quantile(self.cdf_lo + u.clamp(0.0, 1.0) * self.mass)
            .clamp(self.min, self.max)
    }
    /// Mean and sd (by quadrature of the quantile function).
    pub fn mean_sd(&self) -> (f64, f64) {
        let n = 2000;
        let xs: Vec<f64> = (0..n)
            .map(|k| self.quantile((k as f64 + 0.5) / n as f64))
            .collect();
        let m = xs.iter().sum::<f64>() / n as f64;
        let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n as f64;
        (m, v.sqrt())
    }
    /// A short description, e.g. "uniform(0.02, 0.1)".
    pub fn describe(&self) -> String {
        let d = match self.dist {
            Dist::Uniform { min, max } => format!("uniform({min}, {max})"),
            Dist::Normal { mean, sd } => format!("normal({mean}, {sd})"),
            Dist::TruncNormal { mean, sd, min, max } => {
                format!("truncnormal({mean}, {sd}, {min}, {max})")
            }
            Dist::LogNormal { mu, sigma } => format!("lognormal({mu}, {sigma})"),
            Dist::Triangular { min, mode, max } => format!("triangular({min}, {mode}, {max})"),
        };
        if matches!(self.dist, Dist::Uniform { min, max } if min == self.min && max == self.max) {
            d
        } else {
            format!("{d} on [{}, {}]", self.min, self.max)
        }
    }
}
// ------------------------------------------------------------------------------------------
// The checked calibration and one evaluation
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
    /// The observed outline as a cell mask.
    pub(super) obs_mask: Option<Vec<bool>>,
    /// Observed runout along the thalweg (m): the furthest projected runout point.
    pub obs_runout_m: Option<f64>,
    pub obs_volume: Option<VolumeRange>,
    /// Whether the file has an `[optimiser]` section (which stages run: see [`crate::calibrate`]).
    pub has_optimiser: bool,
    /// The site's scene, read once: each evaluation is a variant of it.
    pub base: config::SceneBase,
    /// The base scene's slope metric, computed once for every evaluation on its DEM.
    pub terrain: std::sync::Arc<solver::Terrain>,
    /// The contents of every input file: the scene's, the site file and its observations.
    pub inputs: Vec<config::InputDigest>,
}

/// The dotted overrides that make the scene variant of parameter values `x`.
pub(super) fn overrides_for(params: &[Parameter], x: &[f64]) -> Vec<(String, toml::Value)> {
    params
        .iter()
        .zip(x)
        .map(|(p, v)| (p.name.clone(), toml::Value::Float(*v)))
        .collect()
}

impl Calibration {
    /// The calibration with every default written out (paths absolute), as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(&self.file)
            .unwrap_or_else(|e| format!("# could not serialise the calibration: {e}\n"))
    }

    /// Runs the scene with the parameters `x` (in the order of `params`) and measures it.
    pub fn evaluate(&self, x: &[f64]) -> Result<Measured, CalibError> {
        let ov = overrides_for(&self.params, x);
        let (_, scene) = self.base.variant(&ov)?;
        if !scene.dem.geom.same_grid(&self.site.geom) {
            return Err(CalibError::GridChanged);
        }
        let opts = RunOptions {
            terrain: Some(self.terrain.clone()),
            ..RunOptions::default()
        };
        let out = solver::run(&scene, &opts, &mut ())?;
        if out.stop_reason == solver::StopReason::MaxSteps {
            return Err(CalibError::Unfinished {
                steps: scene.numerics.max_steps,
            });
        }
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
        let mut rep = MetricReport::from_masks(&sim, obs, dom, scene.dem.geom.cell_area())?;
        let mut own_soft_csi = None;
        if self.obs_mask.is_some() {
            let m: Vec<f64> = field
                .iter()
                .zip(&finite)
                .map(|(v, f)| if *f { self.soft.membership(*v) } else { 0.0 })
                .collect();
            rep = rep.with_soft(&soft_confusion(&m, obs, dom));
            own_soft_csi = Some(soft_confusion(&m, &sim, dom).csi());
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
            rep = rep.with_volume(v, r)?;
        }
        let rep = rep.with_objective(&self.file.objective)?;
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
        let g = &scene.dem.geom;
        let point_values = self
            .site
            .points
            .iter()
            .map(|p| match g.cell_of(p.x, p.y) {
                Some((i, j)) => [out.peak_speed[g.idx(i, j)], out.arrival_s[g.idx(i, j)]],
                None => [f64::NAN; 2],
            })
            .collect();
        let front_positions_m = self
            .site
            .front_positions
            .iter()
            .map(|f| crate::measure::front_at(&out.series, f.t_s))
            .collect();
        Ok(Measured {
            objective: rep.objective.unwrap_or(FAILED_PENALTY),
            report: rep,
            classes,
            flow_volumes_m3,
            front_positions_m,
            point_values,
            own_soft_csi,
            moving_fraction: out.moving_fraction(),
            unfinished: out.unfinished(scene.numerics.stop),
            outflow_fraction: out.budget.outflow_fraction(),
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
    /// Simulated front position along the thalweg (m) at each of the site's `front_positions`
    /// times (NaN where the series has none).
    pub front_positions_m: Vec<f64>,
    /// Per site `[[point]]`: the peak speed (m/s) and the arrival time (s; NaN where the
    /// flow never arrived) of its cell.
    pub point_values: Vec<[f64; 2]>,
    /// Soft CSI of the simulated field against its own hard outline (field > threshold): what
    /// this simulation would score if the observed outline were exactly its own, the reachable
    /// top of its soft CSI (the likelihood's area term; `None` without an observed outline).
    pub own_soft_csi: Option<f64>,
    /// Fraction of the volume still moving at the end ([`solver::Outcome::moving_fraction`]).
    pub moving_fraction: f64,
    /// Whether the run ended on a limit with more than 1 % moving
    /// ([`solver::Outcome::unfinished`]): its outline is of an avalanche still under way.
    pub unfinished: bool,
    /// Fraction of the volume that left the terrain ([`solver::Budget::outflow_fraction`]).
    pub outflow_fraction: f64,
}

/// Volume of the avalanche (flowing + deposited) at `t_s`, linear between the recorded rows;
/// the last row's volume once the run has stopped before `t_s`.
pub fn volume_at(series: &[solver::SeriesRow], t_s: f64) -> f64 {
    let v = crate::measure::series_at(series, t_s, |r| r.flowing_volume_m3 + r.deposited_volume_m3);
    if v.is_nan() { 0.0 } else { v }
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
    /// Which stage asked for it: "optimiser", "design", "active", "rerun" or "ppc".
    pub phase: &'static str,
    /// Simulated volumes at the site's `flow_volumes` times (empty when failed).
    pub flow_volumes_m3: Vec<f64>,
    /// Simulated front positions at the site's `front_positions` times (empty when failed).
    pub front_positions_m: Vec<f64>,
    /// [`Measured::point_values`] (empty when failed).
    pub point_values: Vec<[f64; 2]>,
    /// Log-likelihood of the Bayesian calibration's noise model, when it is configured.
    pub log_likelihood: Option<f64>,
    /// [`Measured::own_soft_csi`].
    pub own_soft_csi: Option<f64>,
    /// [`Measured::moving_fraction`] (`None` when failed).
    pub moving_fraction: Option<f64>,
    /// [`Measured::unfinished`] (false when failed).
    pub unfinished: bool,
    /// [`Measured::outflow_fraction`] (`None` when failed).
    pub outflow_fraction: Option<f64>,
}

impl Evaluation {
    /// The evaluation `index` of `params`, from what its run measured or why it failed; no
    /// log-likelihood yet.
    pub fn new(
        index: usize,
        params: Vec<f64>,
        res: &Result<Measured, CalibError>,
        wall_s: f64,
        phase: &'static str,
    ) -> Evaluation {
        match res {
            Ok(m) => Evaluation {
                index,
                params,
                report: Some(m.report.clone()),
                objective: m.objective,
                wall_s,
                status: "ok".into(),
                phase,
                flow_volumes_m3: m.flow_volumes_m3.clone(),
                front_positions_m: m.front_positions_m.clone(),
                point_values: m.point_values.clone(),
                log_likelihood: None,
                own_soft_csi: m.own_soft_csi,
                moving_fraction: Some(m.moving_fraction),
                unfinished: m.unfinished,
                outflow_fraction: Some(m.outflow_fraction),
            },
            Err(e) => Evaluation {
                index,
                params,
                report: None,
                objective: FAILED_PENALTY,
                wall_s,
                status: format!("failed: {e}"),
                phase,
                flow_volumes_m3: Vec::new(),
                front_positions_m: Vec::new(),
                point_values: Vec::new(),
                log_likelihood: None,
                own_soft_csi: None,
                moving_fraction: None,
                unfinished: false,
                outflow_fraction: None,
            },
        }
    }

    /// Whether the run succeeded.
    pub fn ok(&self) -> bool {
        self.report.is_some()
    }
}

// ------------------------------------------------------------------------------------------
// The trace
// ------------------------------------------------------------------------------------------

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
        "moving_fraction",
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
    row.push(opt(e.moving_fraction));
    w.write_record(&row)?;
    w.flush()?;
    Ok(())
}

/// `trace.csv` as it is written: the header at creation, then one flushed row per
/// evaluation, so that an interrupted calibration leaves a usable trace.
pub struct Trace {
    path: PathBuf,
    w: csv::Writer<File>,
}

impl Trace {
    /// Creates the trace at `path` and writes its header.
    pub fn create(path: &Path, params: &[Parameter]) -> Result<Trace, CalibError> {
        let f = File::create(path).map_err(|e| IoError::Io {
            path: path.to_path_buf(),
            action: "create the trace",
            source: e,
        })?;
        let mut w = csv::Writer::from_writer(f);
        w.write_record(trace_header(params))
            .and_then(|_| w.flush().map_err(csv::Error::from))
            .map_err(|e| CalibError::Trace {
                path: path.to_path_buf(),
                source: e,
            })?;
        Ok(Trace {
            path: path.to_path_buf(),
            w,
        })
    }

    /// Appends one evaluation (flushed).
    pub fn write(&mut self, e: &Evaluation) -> Result<(), csv::Error> {
        write_trace_row(&mut self.w, e)
    }

    /// The error of a failed [`Trace::write`], naming the file.
    pub fn error(&self, source: csv::Error) -> CalibError {
        CalibError::Trace {
            path: self.path.clone(),
            source,
        }
    }
}

// ------------------------------------------------------------------------------------------
// The result
// ------------------------------------------------------------------------------------------

/// The simulations of a calibration (every stage) and the best one.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub evaluations: Vec<Evaluation>,
    /// Index (into `evaluations`) and measurement of the best successful evaluation.
    pub best: Option<(usize, Measured)>,
    /// Why the stages stopped: the optimiser's reason, then the Bayesian stage's counts.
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
