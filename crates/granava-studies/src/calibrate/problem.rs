//! The calibration problem: the checked parameters and their priors, the one logit/logistic
//! transform, the evaluation of a parameter vector (a variant of the site's scene, one solver
//! run, its metrics against the observations) and the trace of evaluations.

use std::fs::File;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::CalibError;
use super::file::{CalibFile, ValueError};
use crate::site::{AffectedField, Site};
use granava_core::metrics::{self, MetricReport, SoftThreshold, VolumeRange, soft_confusion};
use granava_core::sampling::Dist;
use granava_core::solver::{self, RunOptions};
use granava_core::terrain::GridGeom;
use granava_files::config;
use granava_files::io::IoError;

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
            .map(|f| granava_core::measure::front_at(&out.series, f.t_s))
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
    let v = granava_core::measure::series_at(series, t_s, |r| {
        r.flowing_volume_m3 + r.deposited_volume_m3
    });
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

/// The machine-readable trace beside `trace.csv`: a header line (the resolved calibration
/// it was made by), then one JSON line per evaluation with everything it measured, every
/// number written exactly (`{:?}`, NaN included), flushed as it is done. `--resume` replays
/// it: an evaluation asked for again with the same parameter values, bit for bit, is taken
/// from it instead of simulated (a simulation's result depends on nothing else), so a
/// resumed calibration gives the results of an uninterrupted one.
pub const RECORDS_FILE: &str = "evaluations.jsonl";

/// The first line of [`RECORDS_FILE`].
#[derive(Serialize, serde::Deserialize)]
struct RecordsHeader {
    granava_version: String,
    /// `calibration.resolved.toml` as this calibration writes it (with its inputs' digests).
    calibration: String,
}

/// One evaluation in [`RECORDS_FILE`]; numbers as exact text (`{:?}`), None as null.
#[derive(Serialize, serde::Deserialize)]
struct Record {
    params: Vec<String>,
    wall_s: f64,
    status: String,
    /// The report's fields in [`report_fields`]'s order; None for a failed evaluation.
    report: Option<Vec<Option<String>>>,
    objective: String,
    flow_volumes_m3: Vec<String>,
    front_positions_m: Vec<String>,
    point_values: Vec<[String; 2]>,
    own_soft_csi: Option<String>,
    moving_fraction: Option<String>,
    unfinished: bool,
    #[serde(default)]
    outflow_fraction: Option<String>,
}

fn num(v: f64) -> String {
    format!("{v:?}")
}

fn key(params: &[f64]) -> String {
    params.iter().map(|v| num(*v)).collect::<Vec<_>>().join(",")
}

/// Every field of a report as text, in one fixed order (the struct literal in
/// [`report_from`] makes a new field a compile error until it is added to both).
fn report_fields(r: &MetricReport) -> Vec<Option<String>> {
    let mut v = vec![Some(r.label.clone())];
    v.extend(
        [r.tp_cells, r.fp_cells, r.fn_cells, r.tn_cells]
            .iter()
            .map(|c| Some(c.to_string())),
    );
    v.extend(
        [
            r.sim_area_m2,
            r.obs_area_m2,
            r.tp_area_m2,
            r.csi,
            r.tpr,
            r.fpr,
            r.hss,
            r.d2pc,
        ]
        .iter()
        .map(|x| Some(num(*x))),
    );
    v.extend(
        [
            r.foc,
            r.soft_csi,
            r.sim_runout_m,
            r.obs_runout_m,
            r.runout_difference_m,
            r.sim_volume_m3,
            r.obs_volume_min_m3,
            r.obs_volume_max_m3,
            r.volume_log_ratio,
            r.volume_log_distance,
            r.objective,
        ]
        .iter()
        .map(|x| x.map(num)),
    );
    v
}

fn report_from(f: &[Option<String>]) -> Option<MetricReport> {
    let s = |i: usize| f.get(i).cloned().flatten();
    let x = |i: usize| s(i).and_then(|t| t.parse::<f64>().ok());
    let n = |i: usize| s(i).and_then(|t| t.parse::<u64>().ok());
    if f.len() != 24 {
        return None;
    }
    Some(MetricReport {
        label: s(0)?,
        tp_cells: n(1)?,
        fp_cells: n(2)?,
        fn_cells: n(3)?,
        tn_cells: n(4)?,
        sim_area_m2: x(5)?,
        obs_area_m2: x(6)?,
        tp_area_m2: x(7)?,
        csi: x(8)?,
        tpr: x(9)?,
        fpr: x(10)?,
        hss: x(11)?,
        d2pc: x(12)?,
        foc: x(13),
        soft_csi: x(14),
        sim_runout_m: x(15),
        obs_runout_m: x(16),
        runout_difference_m: x(17),
        sim_volume_m3: x(18),
        obs_volume_min_m3: x(19),
        obs_volume_max_m3: x(20),
        volume_log_ratio: x(21),
        volume_log_distance: x(22),
        objective: x(23),
    })
}

impl Record {
    fn of(e: &Evaluation) -> Record {
        Record {
            params: e.params.iter().map(|v| num(*v)).collect(),
            wall_s: e.wall_s,
            status: e.status.clone(),
            report: e.report.as_ref().map(report_fields),
            objective: num(e.objective),
            flow_volumes_m3: e.flow_volumes_m3.iter().map(|v| num(*v)).collect(),
            front_positions_m: e.front_positions_m.iter().map(|v| num(*v)).collect(),
            point_values: e
                .point_values
                .iter()
                .map(|p| [num(p[0]), num(p[1])])
                .collect(),
            own_soft_csi: e.own_soft_csi.map(num),
            moving_fraction: e.moving_fraction.map(num),
            unfinished: e.unfinished,
            outflow_fraction: e.outflow_fraction.map(num),
        }
    }

    /// What the evaluation measured (its outline's classes aside: they are not kept), or
    /// why it failed; None when the record does not read.
    fn measured(&self) -> Option<Result<Measured, CalibError>> {
        let f = |t: &String| t.parse::<f64>().ok();
        let fs = |v: &[String]| v.iter().map(f).collect::<Option<Vec<f64>>>();
        let Some(fields) = &self.report else {
            let why = self.status.strip_prefix("failed: ").unwrap_or(&self.status);
            return Some(Err(CalibError::Replayed(why.to_string())));
        };
        Some(Ok(Measured {
            objective: f(&self.objective)?,
            report: report_from(fields)?,
            classes: Vec::new(),
            flow_volumes_m3: fs(&self.flow_volumes_m3)?,
            front_positions_m: fs(&self.front_positions_m)?,
            point_values: self
                .point_values
                .iter()
                .map(|p| Some([f(&p[0])?, f(&p[1])?]))
                .collect::<Option<Vec<_>>>()?,
            own_soft_csi: match &self.own_soft_csi {
                Some(t) => Some(f(t)?),
                None => None,
            },
            moving_fraction: f(self.moving_fraction.as_ref()?)?,
            unfinished: self.unfinished,
            outflow_fraction: match &self.outflow_fraction {
                Some(t) => f(t)?,
                None => 0.0,
            },
        }))
    }
}

/// The evaluations of an interrupted calibration, by their parameter values (see
/// [`RECORDS_FILE`]).
#[derive(Default)]
pub struct Replay {
    by_params: std::collections::HashMap<String, (Result<Measured, String>, f64)>,
}

impl Replay {
    /// Evaluations kept.
    pub fn len(&self) -> usize {
        self.by_params.len()
    }

    pub fn is_empty(&self) -> bool {
        self.by_params.is_empty()
    }

    /// The kept result of the evaluation of `x` and its wall time, if it was done.
    pub fn get(&self, x: &[f64]) -> Option<(Result<Measured, CalibError>, f64)> {
        let (r, wall_s) = self.by_params.get(&key(x))?;
        Some((r.clone().map_err(CalibError::Replayed), *wall_s))
    }
}

/// Reads the records of an interrupted calibration in `dir` for `--resume`: refused when
/// they were made by another calibration (naming the setting that differs); empty when
/// there are none. A last line cut by a kill is left out.
pub fn read_replay(dir: &Path, resolved: &str) -> Result<(Replay, Vec<String>), CalibError> {
    let path = dir.join(RECORDS_FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Ok((Replay::default(), Vec::new()));
        }
        Err(e) => return Err(IoError::from_io(&path, "read the evaluations to resume", e).into()),
    };
    let mut lines = text.lines();
    let header: Option<RecordsHeader> = lines.next().and_then(|l| serde_json::from_str(l).ok());
    let Some(header) = header else {
        return Err(super::invalid(
            &path,
            "is not a granava calibration's record of evaluations (its first line does not read); run without --resume to start again",
        ));
    };
    if header.calibration != resolved {
        let why = granava_files::io::file::changed_key(&header.calibration, resolved)
            .map(|c| format!(": {c}"))
            .unwrap_or_default();
        return Err(super::invalid(
            &path,
            format!(
                "was written by a different calibration{why}; resume with the calibration and files it was made with, or run without --resume to start again"
            ),
        ));
    }
    let mut replay = Replay::default();
    let mut kept = vec![lines_of_header(&header)];
    for line in lines {
        let Some(rec) = serde_json::from_str::<Record>(line).ok() else {
            // Cut by a kill (only the last line can be): left out, simulated again.
            continue;
        };
        let params: Option<Vec<f64>> = rec.params.iter().map(|t| t.parse().ok()).collect();
        let (Some(params), Some(m)) = (params, rec.measured()) else {
            continue;
        };
        replay
            .by_params
            .insert(key(&params), (m.map_err(|e| e.to_string()), rec.wall_s));
        kept.push(line.to_string());
    }
    Ok((replay, kept))
}

fn lines_of_header(h: &RecordsHeader) -> String {
    serde_json::to_string(h).unwrap_or_default()
}

/// `trace.csv` as it is written: the header at creation, then one flushed row per
/// evaluation, so that an interrupted calibration leaves a usable trace; and beside it
/// [`RECORDS_FILE`], what `--resume` replays.
pub struct Trace {
    path: PathBuf,
    w: csv::Writer<File>,
    records: Option<File>,
    /// The evaluations of the interrupted calibration this one resumes.
    pub replay: Option<std::sync::Arc<Replay>>,
}

impl Trace {
    /// Creates the trace at `path` and writes its header; and [`RECORDS_FILE`] beside it,
    /// headed by `resolved` (the resolved calibration), holding `kept` (the lines of an
    /// interrupted calibration's records, header first, when resuming) then each evaluation
    /// not taken from `replay`.
    pub fn create_recorded(
        path: &Path,
        params: &[Parameter],
        resolved: &str,
        kept: &[String],
        replay: Option<std::sync::Arc<Replay>>,
    ) -> Result<Trace, CalibError> {
        let mut t = Trace::create(path, params)?;
        let rpath = path.with_file_name(RECORDS_FILE);
        let head = if kept.is_empty() {
            vec![lines_of_header(&RecordsHeader {
                granava_version: granava_core::VERSION_LINE.to_string(),
                calibration: resolved.to_string(),
            })]
        } else {
            kept.to_vec()
        };
        granava_files::io::write_bytes_atomic(&rpath, (head.join("\n") + "\n").as_bytes())?;
        let f = std::fs::OpenOptions::new()
            .append(true)
            .open(&rpath)
            .map_err(|e| IoError::from_io(&rpath, "open the evaluations' record", e))?;
        t.records = Some(f);
        t.replay = replay;
        Ok(t)
    }

    /// Creates the trace at `path` and writes its header.
    pub fn create(path: &Path, params: &[Parameter]) -> Result<Trace, CalibError> {
        let f = File::create(path).map_err(|e| IoError::Io {
            path: path.to_path_buf(),
            action: "create the trace",
            source: e,
        })?;
        granava_files::io::outdir::note_written(path);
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
            records: None,
            replay: None,
        })
    }

    /// Appends one evaluation (flushed), and its record unless it was replayed from one.
    pub fn write(&mut self, e: &Evaluation) -> Result<(), csv::Error> {
        write_trace_row(&mut self.w, e)?;
        let replayed = self
            .replay
            .as_ref()
            .is_some_and(|r| r.by_params.contains_key(&key(&e.params)));
        if let Some(f) = &mut self.records
            && !replayed
        {
            use std::io::Write as _;
            let line = serde_json::to_string(&Record::of(e)).map_err(std::io::Error::other)? + "\n";
            // One write per line: a kill cuts at most the last.
            f.write_all(line.as_bytes())?;
            f.flush()?;
        }
        Ok(())
    }

    /// Runs `x` as `cal.evaluate` does, or takes its result from the replayed records; with
    /// the wall time (s).
    pub fn evaluate(
        replay: Option<&Replay>,
        cal: &Calibration,
        x: &[f64],
    ) -> (Result<Measured, CalibError>, f64) {
        if let Some(hit) = replay.and_then(|r| r.get(x)) {
            return hit;
        }
        let t0 = std::time::Instant::now();
        let r = cal.evaluate(x);
        (r, t0.elapsed().as_secs_f64())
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
