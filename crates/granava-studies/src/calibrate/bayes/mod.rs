//! Bayesian calibration (the `[bayes]` section of a calibration file): priors, a stated
//! likelihood, Gaussian-process emulators trained on a Latin hypercube and refined by active
//! learning, MCMC on the emulated posterior with R̂ and ESS, the best candidates re-run on the
//! solver, and Sobol indices that say which parameters the observations constrain at all.
//!
//! ```toml
//! [[parameter]]
//! name = "friction.delta_deg"
//! min = 1.0
//! max = 6.0
//! prior = { dist = "normal", mean = 3.0, sd = 1.5 }   # sampling::Dist; truncated to [min, max]
//!                                                      # default: uniform on [min, max]
//! [bayes]
//! design = 30        # Latin hypercube simulations (in prior probability space), seeded
//! active = 20        # active-learning simulations, `batch` at a time (run in parallel)
//! batch = 4
//! chains = 4
//! steps = 4000       # per chain, burn-in included
//! burn_in = 2000     # default steps / 2
//! seed = 1
//! rerun = 5          # best posterior candidates re-run on the solver
//! sobol_samples = 4096
//! inflate = true     # add the emulator's predictive variance (latent + nugget) to σ_k²
//! ppc = 8            # posterior draws re-run for the posterior predictive check (0: none)
//!
//! [likelihood]       # one σ (stated noise) and one discrepancy scale τ per observed quantity
//! area_sigma = 0.05        # on the soft-CSI deficit (dimensionless)
//! runout_sigma_m = 25.0    # on the runout along the thalweg (m)
//! volume_sigma = 0.05      # on ln(deposit volume); default σ/value, or 0.05 (no σ), 0.1 (range)
//! flow_volume_sigma = 0.1  # on ln(volume at a time) of each `flow_volumes` entry
//! discrepancy = "auto"     # "off" | "auto" (default): δ_k only where the check flags | "fixed"
//! area_discrepancy = 0.1   # τ of the area term under "fixed"
//! runout_discrepancy_m = 50.0
//! volume_discrepancy = 0.2
//! flow_volume_discrepancy = 0.2
//! outline_sd_m = 0.0       # positional sd of the observed outline: sets the area target
//! terms = ["area", "runout"]   # optional: only these of the site's terms (default: all)
//! ```
//!
//! **Which stages run** is decided by [`crate::calibrate::run`]: with `[optimiser]` and
//! `[bayes]`, this stage follows the optimiser and its emulators also train on the optimiser's
//! simulations.
//!
//! **Noise model.** Every observation the site has gives one residual r_k(θ): the area term
//! r = (soft CSI of the run against its own outline − soft CSI against the observed one) − b,
//! b the deficit the outline's positional sd leaves a perfect run ([`likelihood::area_target`];
//! 0 for an exact outline, so the target is reachable), the runout r = s_sim − s_obs along the
//! thalweg (needs a runout point; a run reaching no thalweg cell has s_sim = 0), the deposit
//! volume r = ln V − ln V_obs (a value) or the distance of ln V outside [ln min, ln max] (a
//! range: 0 inside), and one r = ln V(t) − ln V_obs(t) per `flow_volumes` entry. They are
//! independent and Gaussian with the stated σ_k: log L(θ) = −½ Σ_k (r_k(θ)/σ_k)².
//!
//! **Discrepancy.** A term may carry a model-discrepancy sd δ_k with a half-normal(τ_k) prior,
//! integrated out by a fixed Gauss–Hermite quadrature ([`likelihood::term_log_lik`]):
//! log L(θ) = Σ_k ln ∫ N(r_k; 0, σ_k² + δ²) p(δ) dδ. With one residual per term τ_k cannot be
//! learned, and a fixed τ_k widens every posterior whether the model fits or not, hiding the
//! bound and shift that would name a misfit. So under "auto" (the default) no term has one;
//! the posterior predictive check ([`ppc`]) of that posterior flags the terms the model
//! cannot reach, those alone get δ_k with τ_k = the distance of the observation from the
//! posterior's simulated median (at least σ_k; [`discrepancy_from_misfit`]), and the MCMC is
//! run again on the same emulators. The check's verdicts stay those of the posterior without
//! it; the console, best.toml and report.md say which terms got one. "fixed": every term with
//! the stated `*_discrepancy` τ_k; "off": none.
//!
//! **Emulator.** Each term's simulated quantity is emulated by its own GP ([`gp`],
//! [`emulator`]) on the unit-cube coordinates of the parameters. With `inflate`, σ_k² is
//! inflated by s_k², the GP's predictive variance of a simulation (latent + nugget): without
//! discrepancy −½ Σ_k [r_k(m_k)²/(σ_k² + s_k²) + ln(1 + s_k²/σ_k²)] (m_k the GP's mean), the
//! marginal likelihood with the emulator's uncertainty and the simulator's own roughness
//! integrated out, so the posterior trusts neither where the solver has not confirmed it.
//! Failed simulations are left out of the training and listed.
//!
//! **Active learning.** After the design: a short MCMC on the emulated posterior, then `batch`
//! of its draws with the largest *latent* predictive variance of log L (the nugget is not
//! reducible by simulating; a posterior draw is where the posterior mass is), at least 0.05
//! apart (unit cube) from each other and from the training points, are simulated; the emulators are refitted; until `active` simulations are done.
//!
//! **MCMC.** [`mcmc`]: adaptive Metropolis in logit coordinates z (x = min + (max − min)σ(z),
//! with the log-Jacobian), one chain per `chains` from prior draws. R̂ and ESS per parameter;
//! the report warns when R̂ > 1.01 or ESS < 400.
//!
//! **Constrained or not.** A parameter is reported *not constrained by these observations*
//! when its posterior sd is more than 0.7 of its prior sd, or when no emulated observed
//! quantity is shown to move with it: for every quantity the lower end of the 95 % bootstrap
//! interval of its total Sobol index is below 0.05; otherwise constrained. Sobol indices
//! ([`sensitivity`]) are computed from the emulators' means over the prior, for log L and for
//! each quantity, with bootstrap intervals from the same evaluations.

pub mod emulator;
pub mod gp;
pub mod likelihood;
pub mod mcmc;
pub mod ppc;
pub mod report;
pub mod sensitivity;

use std::time::Instant;

use super::file::{BayesCfg, Discrepancy};
use super::problem::{Calibration, Evaluation, Measured, Outcome, Parameter, Trace};
use super::{CalibError, Progress};
use crate::site::TRUTH_FILE;
use emulator::{Emulator, dist2, from_z, sample_posterior, unit};
use gp::LooSummary;
use granava_core::diagnostics;
use granava_core::sampling::{Design, design_point, item_rng, open_unit};
use granava_files::config;
use likelihood::{Term, log_likelihood, log_prior};
use mcmc::McmcSettings;
use sensitivity::SobolIndices;

/// File names written by the Bayesian calibration.
pub const POSTERIOR_FILE: &str = "posterior.csv";
pub const SOBOL_FILE: &str = "sobol.csv";
pub const EMULATOR_FILE: &str = "emulator.csv";
pub const CORNER_FILE: &str = "corner.png";

/// Posterior sd / prior sd above which a parameter counts as not constrained.
pub const SD_RATIO_UNCONSTRAINED: f64 = 0.7;
/// Total Sobol index below which a parameter moves an emulated quantity too little to matter.
pub const SOBOL_INERT: f64 = 0.05;
/// Most rows of posterior.csv.
pub const MAX_POSTERIOR_ROWS: usize = 4000;

/// Random streams of the MCMC's starting points: active-learning rounds, the final posterior.
const STREAM_AL_START: u64 = 0xA11;
const STREAM_FINAL_START: u64 = 0xF17;
/// Random stream of the posterior predictive check's draws.
const STREAM_PPC: u64 = 0x99C;

// ------------------------------------------------------------------------------------------
// The result
// ------------------------------------------------------------------------------------------

/// Per-parameter posterior summary.
#[derive(Clone, Debug)]
pub struct ParamSummary {
    pub name: String,
    pub prior: String,
    pub prior_mean: f64,
    pub prior_sd: f64,
    pub mean: f64,
    pub median: f64,
    pub q05: f64,
    pub q95: f64,
    pub sd: f64,
    pub sd_ratio: f64,
    pub s1_loglik: f64,
    pub st_loglik: f64,
    /// Largest total index over the emulated observed quantities.
    pub st_max_quantity: f64,
    /// Largest lower end of the total index's bootstrap interval over those quantities: the
    /// "moves some quantity" half of the rule needs it at least [`SOBOL_INERT`].
    pub st_max_quantity_low: f64,
    pub rhat: f64,
    /// Bulk ESS (rank-normalised): what the median and sd are worth.
    pub ess_bulk: f64,
    /// Tail ESS (5 % and 95 % quantile indicators): what the 90 % interval is worth.
    pub ess_tail: f64,
    pub constrained: bool,
    pub truth: Option<f64>,
    /// (posterior mean − prior mean)/prior sd: how far the observations moved it.
    pub shift_sd: f64,
    /// The bound the posterior lies against (its 5 % or 95 % point within 2 % of the range
    /// from it), for every parameter, constrained or not.
    pub against: Option<Bound>,
}

/// A bound of a parameter's range.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bound {
    Lower,
    Upper,
}

/// A posterior shift larger than this many prior sd is "moved": the observations pushed the
/// parameter, whatever its width says.
pub const MOVED_PRIOR_SD: f64 = 1.0;

impl ParamSummary {
    /// Moved by the observations (|shift| > [`MOVED_PRIOR_SD`]).
    pub fn moved(&self) -> bool {
        self.shift_sd.abs() > MOVED_PRIOR_SD
    }
}

/// A combination of parameters the observations fix although none of them alone is
/// constrained: a principal direction of the posterior (in prior-sd units) whose sd is at most
/// [`SD_RATIO_UNCONSTRAINED`] of the prior's, over the parameters with loadings of at least
/// 0.3 in it.
#[derive(Clone, Debug, PartialEq)]
pub struct Ridge {
    /// (parameter, loading) in prior-sd units, largest first.
    pub loadings: Vec<(String, f64)>,
    /// Posterior sd along the direction over the prior's.
    pub sd_ratio: f64,
}

/// The ridges of the posterior `draws` (parameter columns, physical units): the principal
/// directions of their covariance in prior-sd units (z_k = x_k / prior sd_k; independent priors
/// have unit variance along every direction there) that the data narrow to at most
/// [`SD_RATIO_UNCONSTRAINED`], involve two or more parameters, and are not just one
/// constrained parameter.
pub fn ridges(summary: &[ParamSummary], draws: &[Draw]) -> Vec<Ridge> {
    let d = summary.len();
    if d < 2 || draws.len() < 10 {
        return Vec::new();
    }
    let n = draws.len() as f64;
    let z = |x: &[f64], k: usize| x[k] / summary[k].prior_sd;
    let mean: Vec<f64> = (0..d)
        .map(|k| draws.iter().map(|x| z(&x.1, k)).sum::<f64>() / n)
        .collect();
    let cov = nalgebra::DMatrix::from_fn(d, d, |a, b| {
        draws
            .iter()
            .map(|x| (z(&x.1, a) - mean[a]) * (z(&x.1, b) - mean[b]))
            .sum::<f64>()
            / n
    });
    let eig = nalgebra::SymmetricEigen::new(cov);
    let mut out = Vec::new();
    for (i, &ev) in eig.eigenvalues.iter().enumerate() {
        let ratio = ev.max(0.0).sqrt();
        if ratio > SD_RATIO_UNCONSTRAINED {
            continue;
        }
        let v = eig.eigenvectors.column(i);
        let mut load: Vec<(String, f64)> = (0..d)
            .filter(|&k| v[k].abs() >= 0.3)
            .map(|k| (summary[k].name.clone(), v[k]))
            .collect();
        if load.len() < 2
            || load
                .iter()
                .all(|(n, _)| summary.iter().any(|s| &s.name == n && s.constrained))
        {
            continue;
        }
        load.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
        // The sign of an eigenvector is arbitrary: the largest loading positive.
        if load[0].1 < 0.0 {
            load.iter_mut().for_each(|l| l.1 = -l.1);
        }
        out.push(Ridge {
            loadings: load,
            sd_ratio: ratio,
        });
    }
    out
}

/// One re-run candidate: emulated against simulated.
#[derive(Clone, Debug)]
pub struct Rerun {
    pub index: usize,
    pub params: Vec<f64>,
    pub emulated_log_lik: f64,
    pub emulated_sd: f64,
    pub simulated_log_lik: Option<f64>,
}

/// Emulator quality of one term.
#[derive(Clone, Debug)]
pub struct TermFit {
    pub term: Term,
    pub n: usize,
    pub loo: LooSummary,
    pub length_scales: Vec<f64>,
    pub nugget: f64,
}

/// A training point and its leave-one-out prediction: (unit-cube inputs, simulated, LOO
/// mean, LOO sd).
pub type LooPoint = (Vec<f64>, f64, f64, f64);

/// A kept, thinned posterior draw: (chain, values, log posterior in x space).
pub type Draw = (usize, Vec<f64>, f64);

/// What the Bayesian stage found; its simulations are in the calibration's [`Outcome`].
pub struct BayesOutcome {
    pub terms: Vec<Term>,
    /// Terms the site observes that `likelihood.terms` left out.
    pub left_out: Vec<String>,
    pub fits: Vec<TermFit>,
    pub summary: Vec<ParamSummary>,
    /// Kept, thinned draws.
    pub draws: Vec<Draw>,
    pub acceptance: Vec<f64>,
    pub sobol_loglik: SobolIndices,
    pub sobol_terms: Vec<SobolIndices>,
    pub reruns: Vec<Rerun>,
    /// Index of the best simulation (highest simulated log posterior).
    pub best_index: Option<usize>,
    pub bayes_wall_s: f64,
    pub mcmc_wall_s: f64,
    /// Per term: every training point's (unit-cube inputs, simulated, LOO mean, LOO sd).
    pub emulator_data: Vec<Vec<LooPoint>>,
    pub truth: Option<Vec<Option<f64>>>,
    /// The posterior predictive check, per term, and how many draws it re-ran.
    pub ppc: Vec<ppc::PpcTerm>,
    pub ppc_runs: usize,
    /// The joint predictive check over every term.
    pub ppc_joint: Option<ppc::PpcJoint>,
    /// Combinations the data fix that no single parameter shows ([`ridges`]).
    pub ridges: Vec<Ridge>,
    /// Which terms carry a discrepancy, and why.
    pub discrepancy: DiscrepancyChoice,
    /// Terms whose stated σ is not the noise their twin was made with
    /// ([`likelihood::noise_warnings`]).
    pub noise_warnings: Vec<String>,
}

/// What the calibration did about the model discrepancy.
#[derive(Clone, Debug, PartialEq)]
pub struct DiscrepancyChoice {
    pub mode: Discrepancy,
    /// Under "auto": the terms the predictive check put outside, each given a discrepancy
    /// with τ from its misfit ([`discrepancy_from_misfit`]).
    pub switched: Vec<SwitchedTerm>,
    /// The parameters whose posterior without the discrepancy lay against a bound (empty when
    /// none was switched on): the likely cause of the misfit, which the wider posterior hides.
    pub against_before: Vec<(String, Bound)>,
}

/// A term "auto" gave a discrepancy.
#[derive(Clone, Debug, PartialEq)]
pub struct SwitchedTerm {
    pub term: String,
    /// τ (units of the term's quantity).
    pub tau: f64,
    /// How far outside the check without a discrepancy put the observation (σ_k).
    pub distance_sigma: f64,
}

impl DiscrepancyChoice {
    /// One warning per parameter that lay against a bound before the discrepancy widened it.
    pub fn bound_warnings(&self) -> Vec<String> {
        self.against_before
            .iter()
            .map(|(name, b)| {
                format!(
                    "AGAINST ITS BOUND before the discrepancy: {name}'s posterior under the stated σ alone lies against its {} bound; the observations ask for a value beyond the prior's range, the likely cause of the misfit: widen the range if such values are possible, else check the observations",
                    match b {
                        Bound::Lower => "lower",
                        Bound::Upper => "upper",
                    }
                )
            })
            .collect()
    }

    /// One sentence for the console and the report: which terms carry one, and why.
    pub fn text(&self, ppc_runs: usize) -> String {
        match self.mode {
            Discrepancy::Off => "discrepancy: off (`likelihood.discrepancy = \"off\"`): the stated σ_k alone".into(),
            Discrepancy::Fixed => "discrepancy: fixed (`likelihood.discrepancy = \"fixed\"`): every term widened by the stated τ_k, whatever the fit; the bound and shift warnings then understate a misfit".into(),
            Discrepancy::Auto if ppc_runs == 0 => "discrepancy: none (\"auto\" decides from the predictive check, and `bayes.ppc` = 0 runs none)".into(),
            Discrepancy::Auto if self.switched.is_empty() => "discrepancy: none (\"auto\": the predictive check found every observation within the model's reach)".into(),
            Discrepancy::Auto => format!(
                "discrepancy: on for {} (\"auto\": the predictive check without it put {} outside; τ set from the misfit) and the posterior drawn again with it; other terms: none",
                self.switched
                    .iter()
                    .map(|s| format!("{} (τ = {}, {:.1} σ outside)", s.term, granava_core::numfmt::table(s.tau), s.distance_sigma))
                    .collect::<Vec<_>>()
                    .join(", "),
                if self.switched.len() == 1 { "it" } else { "them" }
            ),
        }
    }
}

/// "auto": gives each term the check `checks` put outside a discrepancy whose scale τ is its
/// misfit, the distance of the observation from the posterior's simulated median (at least
/// σ_k), so that the discrepancy is of the size the data show and no larger. Returns them.
pub fn discrepancy_from_misfit(terms: &mut [Term], checks: &[ppc::PpcTerm]) -> Vec<SwitchedTerm> {
    let mut out = Vec::new();
    for (t, c) in terms.iter_mut().zip(checks) {
        debug_assert_eq!(t.name, c.term);
        if c.consistent != Some(false) {
            continue;
        }
        let misfit = (c.observed_lo - c.sim_median)
            .max(c.sim_median - c.observed_hi)
            .max(0.0);
        let tau = misfit.max(t.sigma);
        t.delta_scale = Some(tau);
        out.push(SwitchedTerm {
            term: t.name.clone(),
            tau,
            distance_sigma: c.distance_sigma,
        });
    }
    out
}

impl BayesOutcome {
    /// Whether parameter `name` is part of a ridge ([`ridges`]).
    pub fn on_ridge(&self, name: &str) -> bool {
        self.ridges
            .iter()
            .any(|rd| rd.loadings.iter().any(|(n, _)| n == name))
    }
}

// ------------------------------------------------------------------------------------------
// Simulations
// ------------------------------------------------------------------------------------------

/// The simulations of the stage: run in parallel, recorded in index order in the trace.
struct Simulations<'a> {
    cal: &'a Calibration,
    /// The likelihood's terms; "auto" gives flagged ones a discrepancy after the check.
    terms: Vec<Term>,
    evals: Vec<Evaluation>,
    trace: &'a mut Trace,
    progress: &'a Progress<'a>,
    best_j: f64,
}

impl Simulations<'_> {
    /// Simulates `points` side by side, one per core (`solver::batch`); records them in
    /// index order as they complete.
    fn run(&mut self, points: &[Vec<f64>], phase: &'static str) -> Result<(), CalibError> {
        let first = self.evals.len();
        let cal = self.cal;
        let replay = self.trace.replay.clone();
        granava_core::solver::batch::run_ordered(
            points.len(),
            |k| super::problem::Trace::evaluate(replay.as_deref(), cal, &points[k]),
            |k, (res, wall_s)| {
                let mut ev = Evaluation::new(first + k, points[k].clone(), &res, wall_s, phase);
                ev.log_likelihood = log_likelihood(&self.terms, &ev);
                self.trace.write(&ev).map_err(|e| self.trace.error(e))?;
                if ev.ok() {
                    self.best_j = self.best_j.min(ev.objective);
                }
                (self.progress)(&ev, self.best_j);
                self.evals.push(ev);
                Ok(())
            },
        )
    }
}

// ------------------------------------------------------------------------------------------
// The stage
// ------------------------------------------------------------------------------------------

/// Runs the Bayesian stage after the optimiser's `prior` simulations (empty without one):
/// design, active learning, MCMC, re-runs, Sobol indices and summaries. Every simulation is
/// written to `trace` as it is done; `t0` is when the calibration began.
pub fn run(
    cal: &Calibration,
    b: &BayesCfg,
    terms: Vec<Term>,
    prior: Option<Outcome>,
    trace: &mut Trace,
    progress: &Progress,
    t0: Instant,
) -> Result<(Outcome, BayesOutcome), CalibError> {
    let params = &cal.params;
    let noise_warnings = likelihood::noise_warnings(cal, &terms);
    let stop = prior
        .as_ref()
        .map_or(String::new(), |r| format!("optimiser: {}; ", r.stop));
    let evals = prior.map_or(Vec::new(), |r| r.evaluations);
    let best_j = evals
        .iter()
        .filter(|e| e.ok())
        .map(|e| e.objective)
        .fold(super::FAILED_PENALTY, f64::min);
    let mut sim = Simulations {
        cal,
        terms,
        evals,
        trace,
        progress,
        best_j,
    };
    sim.run(&design(params, b), "design")?;
    let mut em = active_learning(&mut sim, b)?;
    let tm = Instant::now();
    let mut post = posterior(params, &em, b);
    let mut mcmc_wall_s = tm.elapsed().as_secs_f64();
    // The check runs on the posterior of the terms as configured ("auto": none has a
    // discrepancy yet), so that what it flags is the model's misfit, not a widened one.
    let ppc_runs = ppc_draws(&post.draws, b);
    let first_ppc = sim.evals.len();
    sim.run(&ppc_runs, "ppc")?;
    let ppc = ppc::check(&sim.terms, &sim.evals[first_ppc..]);
    let ppc_joint = ppc::joint(&sim.terms, &sim.evals[first_ppc..]);
    let mode = cal.file.likelihood.discrepancy;
    let switched = if mode == Discrepancy::Auto {
        discrepancy_from_misfit(&mut sim.terms, &ppc)
    } else {
        Vec::new()
    };
    // A discrepancy widens the posterior off a bound it was piled against, and that bound is
    // often the misfit's cause (a release thicker than the prior allows): kept to be said.
    let mut against_before = Vec::new();
    if !switched.is_empty() {
        against_before = params
            .iter()
            .zip(bounds_of(params, &post.xs_chains))
            .filter_map(|(p, b)| b.map(|b| (p.name.clone(), b)))
            .collect();
        // The GPs emulate the quantities, not the likelihood: only the terms change.
        em.terms = sim.terms.clone();
        let tm = Instant::now();
        post = posterior(params, &em, b);
        mcmc_wall_s += tm.elapsed().as_secs_f64();
        for e in &mut sim.evals {
            e.log_likelihood = log_likelihood(&sim.terms, e);
        }
    }
    let reruns = rerun_best(&mut sim, &em, &post.draws, b.rerun)?;
    let terms = sim.terms.clone();
    let (sobol_loglik, sobol_terms) = sobol(params, &em, b);
    let truth = read_truth(cal);
    let summary = summarise(params, &post.xs_chains, &sobol_loglik, &sobol_terms, &truth);
    let fits = term_fits(&terms, &em);
    let emulator_data = loo_points(&em);
    let evals = std::mem::take(&mut sim.evals);
    let (best_index, best) = best_simulation(cal, &evals);
    let n_active = evals.iter().filter(|e| e.phase == "active").count();
    let stop = format!(
        "{stop}{} design + {n_active} active + {} re-run + {} predictive-check simulations",
        b.design,
        reruns.len(),
        ppc_runs.len()
    );
    let wall_s = t0.elapsed().as_secs_f64();
    let outcome = Outcome {
        evaluations: evals,
        best,
        stop,
        wall_s,
        geom: cal.site.geom.clone(),
        method: if cal.has_optimiser {
            format!(
                "{:?}, then Bayesian (GP emulators, active learning, adaptive Metropolis)",
                cal.file.optimiser.method
            )
        } else {
            "Bayesian (GP emulators, active learning, adaptive Metropolis)".into()
        },
    };
    let left_out = likelihood::site_terms(cal)
        .into_iter()
        .map(|t| t.name)
        .filter(|n| !terms.iter().any(|t| &t.name == n))
        .collect();
    let ridges = ridges(&summary, &post.draws);
    let bayes = BayesOutcome {
        terms,
        left_out,
        fits,
        summary,
        draws: post.draws,
        acceptance: post.acceptance,
        sobol_loglik,
        sobol_terms,
        reruns,
        best_index,
        bayes_wall_s: wall_s,
        mcmc_wall_s,
        emulator_data,
        truth,
        ridges,
        ppc,
        ppc_runs: ppc_runs.len(),
        ppc_joint,
        discrepancy: DiscrepancyChoice {
            mode,
            switched,
            against_before,
        },
        noise_warnings,
    };
    Ok((outcome, bayes))
}

/// The design: a seeded Latin hypercube in prior probability space.
fn design(params: &[Parameter], b: &BayesCfg) -> Vec<Vec<f64>> {
    let d = params.len();
    (0..b.design)
        .map(|i| {
            let u = design_point(Design::LatinHypercube, b.seed, b.design, i, d);
            params
                .iter()
                .zip(&u)
                .map(|(p, u)| p.prior.quantile(*u))
                .collect()
        })
        .collect()
}

/// Active learning: emulators fitted on every simulation so far, then `batch` points of the
/// largest predictive variance among short-MCMC posterior draws simulated, until `active`
/// simulations are done. Returns the emulators fitted on every simulation.
fn active_learning(sim: &mut Simulations, b: &BayesCfg) -> Result<Emulator, CalibError> {
    let params = &sim.cal.params;
    let mut em = Emulator::fit(params, &sim.terms, &sim.evals, b.inflate)?;
    let mut done = 0;
    let mut round = 0u64;
    while done < b.active {
        let k = b.batch.min(b.active - done);
        let pts = active_points(sim, &em, b, round, k);
        if pts.is_empty() {
            break;
        }
        sim.run(&pts, "active")?;
        done += pts.len();
        round += 1;
        em = Emulator::fit(params, &sim.terms, &sim.evals, b.inflate)?;
    }
    Ok(em)
}

/// The `k` points of active-learning round `round`: posterior draws of the largest predictive
/// variance of log L, at least 0.05 apart (unit cube) from each other and from the successful
/// simulations; too few far-enough ones are made up by the highest-variance ones anyway.
fn active_points(
    sim: &Simulations,
    em: &Emulator,
    b: &BayesCfg,
    round: u64,
    k: usize,
) -> Vec<Vec<f64>> {
    let params = &sim.cal.params;
    let s = McmcSettings {
        steps: 1500,
        burn_in: 750,
        seed: b.seed.wrapping_add(1000 + round),
        init_scale: 0.3,
    };
    let ch = sample_posterior(params, em, b.chains, &s, STREAM_AL_START + round);
    let mut cands: Vec<(f64, Vec<f64>)> = ch
        .draws
        .iter()
        .flat_map(|c| c.iter().step_by(5))
        .map(|z| {
            let (u, _) = from_z(params, z);
            (em.log_lik(&u).var_latent, u)
        })
        .collect();
    cands.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut taken: Vec<Vec<f64>> = sim
        .evals
        .iter()
        .filter(|e| e.ok())
        .map(|e| unit(params, &e.params))
        .collect();
    let mut chosen = Vec::new();
    let min_d2 = 0.05f64.powi(2);
    for (_, u) in &cands {
        if chosen.len() >= k {
            break;
        }
        if taken.iter().all(|t| dist2(t, u) >= min_d2) {
            taken.push(u.clone());
            chosen.push(u.clone());
        }
    }
    for (_, u) in &cands {
        if chosen.len() >= k {
            break;
        }
        if chosen.iter().all(|c| dist2(c, u) > 1e-8) {
            chosen.push(u.clone());
        }
    }
    chosen
        .iter()
        .map(|u| params.iter().zip(u).map(|(p, v)| p.from_unit(*v)).collect())
        .collect()
}

/// The final MCMC's draws.
struct Posterior {
    /// Kept, thinned to at most [`MAX_POSTERIOR_ROWS`].
    draws: Vec<Draw>,
    /// Every post-burn-in draw's values, per chain.
    xs_chains: Vec<Vec<Vec<f64>>>,
    acceptance: Vec<f64>,
}

/// The posterior: `chains` × `steps` of adaptive Metropolis on the emulators.
fn posterior(params: &[Parameter], em: &Emulator, b: &BayesCfg) -> Posterior {
    let s = McmcSettings {
        steps: b.steps,
        burn_in: b.burn_in(),
        seed: b.seed,
        init_scale: 0.3,
    };
    let ch = sample_posterior(params, em, b.chains, &s, STREAM_FINAL_START);
    let kept = ch.draws.first().map_or(0, |c| c.len());
    let thin = (b.chains * kept).div_ceil(MAX_POSTERIOR_ROWS).max(1);
    let mut draws: Vec<Draw> = Vec::new();
    let mut xs_chains: Vec<Vec<Vec<f64>>> = Vec::new();
    for (c, chain) in ch.draws.iter().enumerate() {
        let mut xc = Vec::new();
        for (k, z) in chain.iter().enumerate() {
            let (u, x) = from_z(params, z);
            if k % thin == 0 {
                let lp = log_prior(params, &x) + em.log_lik(&u).ll;
                draws.push((c, x.clone(), lp));
            }
            xc.push(x);
        }
        xs_chains.push(xc);
    }
    Posterior {
        draws,
        xs_chains,
        acceptance: ch.acceptance,
    }
}

/// Re-runs on the solver the `n` kept draws of the highest emulated log posterior, at least
/// 0.02 apart (unit cube).
fn rerun_best(
    sim: &mut Simulations,
    em: &Emulator,
    draws: &[Draw],
    n: usize,
) -> Result<Vec<Rerun>, CalibError> {
    let cal = sim.cal;
    let params = &cal.params;
    let mut order: Vec<usize> = (0..draws.len()).collect();
    order.sort_by(|a, b| draws[*b].2.total_cmp(&draws[*a].2));
    let mut picks: Vec<Vec<f64>> = Vec::new();
    for i in order {
        if picks.len() >= n {
            break;
        }
        let u = unit(params, &draws[i].1);
        if picks
            .iter()
            .all(|p| dist2(&unit(params, p), &u) >= 0.02f64.powi(2))
        {
            picks.push(draws[i].1.clone());
        }
    }
    let first = sim.evals.len();
    sim.run(&picks, "rerun")?;
    Ok(picks
        .iter()
        .enumerate()
        .map(|(k, x)| {
            let e = em.log_lik(&unit(params, x));
            Rerun {
                index: first + k,
                params: x.clone(),
                emulated_log_lik: e.ll,
                emulated_sd: e.var_sim.sqrt(),
                simulated_log_lik: sim.evals[first + k].log_likelihood,
            }
        })
        .collect())
}

/// The posterior predictive check's `ppc` draws: kept posterior draws picked at random, draw i
/// from stream (`seed`, [`STREAM_PPC`], i).
fn ppc_draws(draws: &[Draw], b: &BayesCfg) -> Vec<Vec<f64>> {
    if draws.is_empty() {
        return Vec::new();
    }
    (0..b.ppc)
        .map(|i| {
            let mut rng = item_rng(b.seed, STREAM_PPC, i as u64);
            let k = ((open_unit(&mut rng) * draws.len() as f64) as usize).min(draws.len() - 1);
            draws[k].1.clone()
        })
        .collect()
}

/// Sobol indices of the emulated log L and of each emulated quantity, over the prior.
fn sobol(params: &[Parameter], em: &Emulator, b: &BayesCfg) -> (SobolIndices, Vec<SobolIndices>) {
    let sob_f = |u: &[f64]| -> Vec<f64> {
        let x: Vec<f64> = params
            .iter()
            .zip(u)
            .map(|(p, v)| p.prior.quantile(*v))
            .collect();
        let uu = unit(params, &x);
        let mut out = vec![em.log_lik_mean(&uu)];
        out.extend(em.gps.iter().map(|g| g.mean(&uu)));
        out
    };
    let nt = em.terms.len();
    let mut sob = sensitivity::sobol_indices(
        &sob_f,
        params.len(),
        nt + 1,
        b.sobol_samples,
        b.seed ^ 0x50B0,
    );
    let terms = sob.split_off(1);
    (sob.remove(0), terms)
}

/// Per parameter: the posterior's moments and quantiles, R̂, ESS, and the verdict.
fn summarise(
    params: &[Parameter],
    xs_chains: &[Vec<Vec<f64>>],
    sobol_loglik: &SobolIndices,
    sobol_terms: &[SobolIndices],
    truth: &Option<Vec<Option<f64>>>,
) -> Vec<ParamSummary> {
    params
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let per_chain: Vec<Vec<f64>> = xs_chains
                .iter()
                .map(|c| c.iter().map(|x| x[k]).collect())
                .collect();
            let mut all: Vec<f64> = per_chain.iter().flatten().copied().collect();
            all.sort_by(f64::total_cmp);
            let n = all.len() as f64;
            let mean = all.iter().sum::<f64>() / n;
            let sd = (all.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
            let (pm, psd) = p.prior.mean_sd();
            let st_max = sobol_terms
                .iter()
                .map(|s| s.total[k])
                .fold(f64::NEG_INFINITY, f64::max);
            let st_max_low = sobol_terms
                .iter()
                .map(|s| s.total_ci[k].0)
                .fold(f64::NEG_INFINITY, f64::max);
            let ratio = sd / psd;
            ParamSummary {
                name: p.name.clone(),
                prior: p.prior.describe(),
                prior_mean: pm,
                prior_sd: psd,
                mean,
                median: quantile_sorted(&all, 0.5),
                q05: quantile_sorted(&all, 0.05),
                q95: quantile_sorted(&all, 0.95),
                sd,
                sd_ratio: ratio,
                s1_loglik: sobol_loglik.first[k],
                st_loglik: sobol_loglik.total[k],
                st_max_quantity: st_max,
                st_max_quantity_low: st_max_low,
                rhat: diagnostics::rank_rhat(&per_chain),
                ess_bulk: diagnostics::ess_bulk(&per_chain),
                ess_tail: diagnostics::ess_tail(&per_chain),
                // Constrained only when some quantity is shown to move with it: a point
                // estimate above the threshold with an interval reaching below is not enough.
                constrained: ratio <= SD_RATIO_UNCONSTRAINED && st_max_low >= SOBOL_INERT,
                truth: truth.as_ref().and_then(|t| t[k]),
                shift_sd: (mean - pm) / psd,
                against: against(p, &all),
            }
        })
        .collect()
}

/// The bound a posterior lies against: its 5 % or 95 % point (of the sorted values `all`)
/// within 2 % of the range from it.
fn against(p: &Parameter, all: &[f64]) -> Option<Bound> {
    let span = p.max - p.min;
    let (q05, q95) = (quantile_sorted(all, 0.05), quantile_sorted(all, 0.95));
    if q95 > p.max - 0.02 * span {
        Some(Bound::Upper)
    } else if q05 < p.min + 0.02 * span {
        Some(Bound::Lower)
    } else {
        None
    }
}

/// Per parameter, the bound the posterior draws `xs_chains` lie against, if any.
fn bounds_of(params: &[Parameter], xs_chains: &[Vec<Vec<f64>>]) -> Vec<Option<Bound>> {
    params
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let mut all: Vec<f64> = xs_chains.iter().flatten().map(|x| x[k]).collect();
            all.sort_by(f64::total_cmp);
            against(p, &all)
        })
        .collect()
}

/// The emulators' quality per term.
fn term_fits(terms: &[Term], em: &Emulator) -> Vec<TermFit> {
    terms
        .iter()
        .zip(&em.gps)
        .map(|(t, g)| TermFit {
            term: t.clone(),
            n: g.data().0.len(),
            loo: g.loo_summary(),
            length_scales: g.hyper.ln_len.iter().map(|l| l.exp()).collect(),
            nugget: g.nugget(),
        })
        .collect()
}

/// Per term: every training point with its leave-one-out prediction.
fn loo_points(em: &Emulator) -> Vec<Vec<LooPoint>> {
    em.gps
        .iter()
        .map(|g| {
            let (x, y) = g.data();
            x.iter()
                .zip(y)
                .zip(g.loo())
                .map(|((u, y), (m, v))| (u.clone(), *y, m, v.sqrt()))
                .collect()
        })
        .collect()
}

/// The best simulation: the highest simulated log posterior; measured again for its map.
fn best_simulation(
    cal: &Calibration,
    evals: &[Evaluation],
) -> (Option<usize>, Option<(usize, Measured)>) {
    let best_index = evals
        .iter()
        .filter_map(|e| {
            Some((
                e.index,
                e.log_likelihood? + log_prior(&cal.params, &e.params),
            ))
        })
        .filter(|(_, v)| v.is_finite())
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i);
    let best = match best_index {
        Some(i) => cal.evaluate(&evals[i].params).ok().map(|m| (i, m)),
        None => None,
    };
    (best_index, best)
}

/// Reads the twin's truth (`truth.toml` next to the site, its `[overrides]`), if any.
pub fn read_truth(cal: &Calibration) -> Option<Vec<Option<f64>>> {
    let p = cal.site.path.parent()?.join(TRUTH_FILE);
    let t: toml::Table = toml::from_str(&std::fs::read_to_string(p).ok()?).ok()?;
    let ov = t.get("overrides")?.as_table()?;
    let mut any = false;
    let v: Vec<Option<f64>> = cal
        .params
        .iter()
        .map(|p| {
            let r = ov
                .get(&p.name)
                .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)));
            // A parameter the twin did not override has the scene's own value.
            let r = r.or_else(|| scene_value(cal, &p.name));
            any |= r.is_some();
            r
        })
        .collect();
    any.then_some(v)
}

fn scene_value(cal: &Calibration, name: &str) -> Option<f64> {
    cal.base.number(&config::DottedKey::parse(name).ok()?)
}

/// Linear-interpolation quantile of sorted values; NaN when empty.
fn quantile_sorted(s: &[f64], q: f64) -> f64 {
    if s.is_empty() {
        return f64::NAN;
    }
    let pos = q * (s.len() - 1) as f64;
    let (i, f) = (pos.floor() as usize, pos.fract());
    if i + 1 < s.len() {
        s[i] * (1.0 - f) + s[i + 1] * f
    } else {
        s[i]
    }
}
