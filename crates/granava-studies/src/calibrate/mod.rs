//! Calibration of scene parameters against a site's observations (`granava calibrate`): an
//! optimiser (Nelder–Mead or particle swarm, from argmin, [`optimise`]) minimising a
//! [`granava_core::metrics::Objective`] of the simulated outcome against the observed one, and/or
//! the Bayesian calibration ([`bayes`]: GP emulators, MCMC, Sobol indices).
//!
//! | file | what |
//! |---|---|
//! | [`file`] | the serde types of a calibration file, their validation, [`Calibration::load`] |
//! | [`problem`] | parameters and priors, the logit transform, one evaluation, the trace |
//! | [`optimise`] | the optimiser stage |
//! | [`bayes`] | the Bayesian stage: likelihood, emulators, MCMC, Sobol, its outputs |
//! | `write` | every output file, once, from the in-memory [`CalibResult`] |
//! | `mod` | [`run`]: which stages run, then the writer |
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
//! **Which stages run.** `[optimiser]` alone (or neither section): the optimiser. `[bayes]`
//! alone (its `[likelihood]` and priors: see [`bayes`]): the Bayesian calibration alone. Both:
//! the optimiser first, then the Bayesian calibration, whose emulators also train on the
//! optimiser's simulations.
//!
//! **Trace.** Every evaluation is appended to `trace.csv` and flushed as soon as it is done,
//! so an interrupted calibration leaves a usable trace; with `[bayes]` each row carries its
//! log-likelihood from the start.

pub mod bayes;
pub use granava_files::config::calibration as file;
mod load;
pub mod optimise;
pub mod problem;
mod write;

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::site::SiteError;
use granava_core::metrics::MetricError;
use granava_core::solver::SolverError;
use granava_files::config::ConfigError;
use granava_files::io::{FileError, IoError, outdir};
use granava_files::plot::PlotError;

pub use file::{BayesCfg, CalibFile, LikelihoodCfg, Method, OptimiserCfg, ParameterCfg, SoftCfg};
pub use problem::{
    Calibration, Evaluation, FAILED_PENALTY, Measured, Outcome, Parameter, Prior, RECORDS_FILE,
    Trace, trace_header, volume_at, write_trace_row,
};
pub use write::{
    BEST_FILE, REPORT_FILE, RESOLVED_FILE, TRACE_FILE, best_toml, outflow_warning, resolved_toml,
    run_warnings, unfinished_warning, write_outputs,
};

/// An error of a calibration file or of a calibration; messages name the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The calibration file is unreadable, not valid TOML, or holds a wrong value.
    #[error(transparent)]
    File(#[from] FileError),
    #[error("{path}: `site`: {source}")]
    Site {
        path: PathBuf,
        source: Box<SiteError>,
    },
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error("optimiser: {0}")]
    Optimiser(String),
    /// The trace could not be written.
    #[error("{path}: cannot write the trace: {source}")]
    Trace { path: PathBuf, source: csv::Error },
    /// A CSV output could not be written.
    #[error("{path}: cannot write: {source}")]
    Csv { path: PathBuf, source: csv::Error },
    /// An evaluation's scene variant was refused.
    #[error(transparent)]
    Scene(Box<ConfigError>),
    /// An evaluation's parameters moved the scene off the site's grid.
    #[error("the parameters change the scene's grid")]
    GridChanged,
    /// An evaluation's solver run failed.
    #[error(transparent)]
    Solver(Box<SolverError>),
    /// An evaluation's run ended at `numerics.max_steps`, unfinished.
    #[error(
        "the run stopped at numerics.max_steps = {steps} before its stop rule, so its outcome is unfinished; raise numerics.max_steps or lower numerics.t_end_s"
    )]
    Unfinished { steps: u64 },
    /// An evaluation's metrics could not be computed.
    #[error(transparent)]
    Metric(#[from] MetricError),
    /// An evaluation replayed by `--resume` from the record of the interrupted calibration,
    /// which failed then for this reason.
    #[error("{0}")]
    Replayed(String),
    /// An emulator could not be fitted.
    #[error("emulator of `{term}`: {msg}")]
    Emulator { term: String, msg: String },
}

impl From<ConfigError> for CalibError {
    fn from(e: ConfigError) -> Self {
        CalibError::Scene(Box::new(e))
    }
}

impl From<SolverError> for CalibError {
    fn from(e: SolverError) -> Self {
        CalibError::Solver(Box::new(e))
    }
}

impl From<IoError> for CalibError {
    fn from(e: IoError) -> Self {
        CalibError::File(e.into())
    }
}

fn invalid(path: &Path, msg: impl Into<String>) -> CalibError {
    FileError::invalid(path, msg).into()
}

/// Called after every simulation with it and the best objective so far.
pub type Progress<'a> = dyn Fn(&Evaluation, f64) + Sync + 'a;

/// What a calibration found; [`run`] has written its files.
pub struct CalibResult {
    /// Every simulation of every stage, in index order, and the best one.
    pub outcome: Outcome,
    /// The Bayesian stage's findings, when the file has `[bayes]`.
    pub bayes: Option<bayes::BayesOutcome>,
    /// The files written, in `out`.
    pub files: Vec<&'static str>,
    /// Evaluations of an interrupted calibration that `--resume` found to replay.
    pub resumed: usize,
}

impl Calibration {
    /// The simulations a calibration will run in all (for a progress bar), with
    /// `max_evaluations` replacing the optimiser's budget.
    pub fn simulation_budget(&self, max_evaluations: Option<usize>) -> usize {
        let opt_budget = max_evaluations.unwrap_or(self.file.optimiser.max_evaluations);
        match &self.file.bayes {
            None => opt_budget,
            Some(b) => {
                (if self.has_optimiser { opt_budget } else { 0 })
                    + b.design
                    + b.active
                    + b.rerun
                    + b.ppc
            }
        }
    }

    /// Before any simulation: a warning when fitting the emulators (a Cholesky factorisation
    /// of the n × n covariance per hyperparameter trial, per term, per active-learning round)
    /// will add more than a minute, with the estimate and how to shorten it. Measured here
    /// on one factorisation; below 300 training points a fit takes seconds and nothing is
    /// measured.
    pub fn emulator_time_warning(&self, max_evaluations: Option<usize>) -> Option<String> {
        let b = self.file.bayes.as_ref()?;
        let opt = if self.has_optimiser {
            max_evaluations.unwrap_or(self.file.optimiser.max_evaluations)
        } else {
            0
        };
        let (d, terms) = (self.params.len(), bayes::likelihood::terms(self).len());
        let n_max = opt + b.design + b.active;
        if n_max < 300 || terms == 0 {
            return None;
        }
        let t_max = bayes::gp::factorisation_seconds(n_max, d);
        // One fit before active learning, then one after each batch, on the points so far.
        let mut sizes = vec![opt + b.design];
        let mut done = 0;
        while done < b.active {
            done += b.batch.max(1).min(b.active - done);
            sizes.push(opt + b.design + done);
        }
        // A fit makes about a sixth of its most factorisations (measured on 2 cores: 3 starts
        // in parallel, d 2–4, 100–800 points); terms and starts share the threads.
        let per_fit = bayes::gp::fit_factorisations_max(d) as f64 / 6.0 * 2.0;
        let threads = rayon::current_num_threads().clamp(1, 3 * terms) as f64;
        let secs: f64 = sizes
            .iter()
            .map(|&n| t_max * (n as f64 / n_max as f64).powi(3) * per_fit * terms as f64 / threads)
            .sum();
        (secs > 60.0).then(|| {
            format!(
                "the emulators will be fitted {} times on up to {n_max} simulations ({terms} likelihood term{}, {d} parameter{}): about {} of fitting on this machine on top of the simulations (one factorisation of {n_max} points takes {:.2} s, and its cost grows as n³). Lower `bayes.design`, `bayes.active` or the optimiser's budget, or raise `bayes.batch`, to shorten it",
                sizes.len(),
                if terms == 1 { "" } else { "s" },
                if d == 1 { "" } else { "s" },
                granava_core::numfmt::duration(secs),
                t_max
            )
        })
    }
}

/// Runs the calibration into `out`: the stages the file asks for (the optimiser and/or the
/// Bayesian calibration), `trace.csv` written as they go, then every other output written
/// once from the result. `max_evaluations` replaces the optimiser's budget; `version` goes
/// into the outputs.
pub fn run(
    cal: &Calibration,
    out: &Path,
    max_evaluations: Option<usize>,
    version: &str,
    progress: &Progress,
) -> Result<CalibResult, CalibError> {
    run_with(cal, out, max_evaluations, version, progress, false)
}

/// [`run`], taking over with `force` a folder that holds files granava cannot tell are an
/// earlier calibration's ([`granava_files::io::outdir::prepare`]). Every file of an earlier
/// calibration is removed before the first simulation, and `manifest.json`, listing every
/// file, is written last.
pub fn run_with(
    cal: &Calibration,
    out: &Path,
    max_evaluations: Option<usize>,
    version: &str,
    progress: &Progress,
    force: bool,
) -> Result<CalibResult, CalibError> {
    run_resumable(cal, out, max_evaluations, version, progress, force, false)
}

/// [`run_with`]; with `resume`, carries on from the evaluations an interrupted calibration
/// of the same file left in `out` ([`problem::RECORDS_FILE`]): each is replayed where the
/// search asks for the same values again, so the results are those of an uninterrupted run.
pub fn run_resumable(
    cal: &Calibration,
    out: &Path,
    max_evaluations: Option<usize>,
    version: &str,
    progress: &Progress,
    force: bool,
    resume: bool,
) -> Result<CalibResult, CalibError> {
    let resolved = resolved_toml(cal, version);
    let (replay, kept) = if resume {
        problem::read_replay(out, &resolved)?
    } else {
        Default::default()
    };
    let keep: Vec<String> = if kept.is_empty() {
        Vec::new()
    } else {
        vec![problem::RECORDS_FILE.to_string()]
    };
    let inputs: Vec<PathBuf> = std::iter::once(cal.path.clone())
        .chain(cal.inputs.iter().map(|d| d.path.clone()))
        .collect();
    let prep = outdir::prepare(out, outdir::CALIBRATE, force, &keep, &inputs)?;
    let rec = Recording {
        resolved: &resolved,
        kept: &kept,
        replay: (!replay.is_empty()).then(|| std::sync::Arc::new(replay)),
    };
    let mut res = run_stages(cal, out, max_evaluations, progress, &rec)?;
    res.resumed = rec.replay.as_ref().map_or(0, |r| r.len());
    write_outputs(cal, &res, out, version)?;
    let checks = res
        .bayes
        .as_ref()
        .filter(|b| b.ppc_runs > 0)
        .and_then(|b| serde_json::to_value(bayes::report::check_table(b)).ok())
        .map(|c| serde_json::json!({ "predictive_check": c }));
    prep.write_manifest_with(version, checks)?;
    Ok(res)
}

/// Files every calibration writes, and those the Bayesian stage adds.
const OPTIMISER_FILES: [&str; 6] = [
    TRACE_FILE,
    problem::RECORDS_FILE,
    BEST_FILE,
    REPORT_FILE,
    "objective.png",
    "best_map.png",
];
const BAYES_FILES: [&str; 5] = [
    bayes::POSTERIOR_FILE,
    bayes::ppc::PPC_FILE,
    bayes::SOBOL_FILE,
    bayes::EMULATOR_FILE,
    bayes::CORNER_FILE,
];

/// How the trace records its evaluations: the resolved calibration, the records kept from an
/// interrupted one and their replay.
struct Recording<'a> {
    resolved: &'a str,
    kept: &'a [String],
    replay: Option<std::sync::Arc<problem::Replay>>,
}

impl Recording<'_> {
    fn trace(&self, path: &Path, params: &[Parameter]) -> Result<Trace, CalibError> {
        Trace::create_recorded(path, params, self.resolved, self.kept, self.replay.clone())
    }
}

/// The stages, in memory; only the trace is written.
fn run_stages(
    cal: &Calibration,
    out: &Path,
    max_evaluations: Option<usize>,
    progress: &Progress,
    rec: &Recording,
) -> Result<CalibResult, CalibError> {
    let t0 = Instant::now();
    let trace_path = out.join(TRACE_FILE);
    let Some(b) = &cal.file.bayes else {
        let budget = optimise::budget(cal, max_evaluations)?;
        let mut trace = rec.trace(&trace_path, &cal.params)?;
        let outcome = optimise::run(cal, budget, &mut trace, None, progress)?;
        return Ok(CalibResult {
            outcome,
            bayes: None,
            files: OPTIMISER_FILES.to_vec(),
            resumed: 0,
        });
    };
    let terms = likelihood_terms(cal)?;
    let budget = if cal.has_optimiser {
        Some(optimise::budget(cal, max_evaluations)?)
    } else {
        None
    };
    let mut trace = rec.trace(&trace_path, &cal.params)?;
    let optimised = match budget {
        Some(n) => Some(optimise::run(cal, n, &mut trace, Some(&terms), progress)?),
        None => None,
    };
    let (outcome, r) = bayes::run(cal, b, terms, optimised, &mut trace, progress, t0)?;
    if !r.discrepancy.switched.is_empty() {
        // The rows written before "auto" switched a discrepancy on carry the log-likelihood
        // under the stated σ alone: written again under the terms the posterior was drawn
        // with, which the best simulation is chosen by.
        drop(trace);
        let mut trace = Trace::create(&trace_path, &cal.params)?;
        for e in &outcome.evaluations {
            trace.write(e).map_err(|err| trace.error(err))?;
        }
    }
    Ok(CalibResult {
        outcome,
        bayes: Some(r),
        files: [OPTIMISER_FILES.as_slice(), &BAYES_FILES].concat(),
        resumed: 0,
    })
}

/// The likelihood's terms; the site must observe something they can use.
fn likelihood_terms(cal: &Calibration) -> Result<Vec<bayes::likelihood::Term>, CalibError> {
    let terms = bayes::likelihood::terms(cal);
    if terms.is_empty() {
        return Err(invalid(
            &cal.path,
            "the site observes nothing the likelihood can use (an outline, a runout point on the thalweg, a deposit volume or flow volumes)",
        ));
    }
    Ok(terms)
}
