//! The optimiser stage: argmin's Nelder–Mead (in logistic coordinates, restarted from the best
//! point while that helps) or particle swarm (on the unit cube), each evaluation a solver run
//! recorded in the trace.

use std::sync::Mutex;
use std::time::Instant;

use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;
use argmin::solver::particleswarm::ParticleSwarm;

use super::bayes::likelihood::{self, Term};
use super::file::Method;
use super::problem::{
    Calibration, Evaluation, FAILED_PENALTY, LOGIT_EPS_OPTIMISER, Measured, Outcome, Trace,
    logistic, logit,
};
use super::{CalibError, Progress, invalid};

/// How the optimiser's coordinates map to parameter values.
#[derive(Clone, Copy, Debug)]
enum Transform {
    /// x = min + (max − min)·σ(z), z ∈ ℝ.
    Logistic,
    /// x = min + (max − min)·u, u ∈ [0, 1].
    Unit,
}

/// What the evaluations share: the budget's count, the trace, the evaluations and the best.
struct Shared<'t> {
    next: usize,
    exhausted: bool,
    trace: &'t mut Trace,
    /// The first failed trace write; the search goes on and the stage fails at its end.
    trace_error: Option<csv::Error>,
    evals: Vec<Evaluation>,
    best: Option<(usize, Measured)>,
}

/// The simulation as argmin's cost function.
#[derive(Clone, Copy)]
struct Cost<'a, 't> {
    cal: &'a Calibration,
    transform: Transform,
    budget: usize,
    shared: &'a Mutex<Shared<'t>>,
    /// The Bayesian likelihood's terms, when `[bayes]` follows: the trace's rows get their
    /// log-likelihood as they are written.
    likelihood: Option<&'a [Term]>,
    progress: &'a Progress<'a>,
    /// The evaluations of the calibration this one resumes.
    replay: Option<&'a super::problem::Replay>,
}

const BUDGET_MSG: &str = "evaluation budget reached";

/// Nelder–Mead restarts at most this many times from the best point (with a simplex half as
/// large each time) while a restart still improves the objective by more than the tolerance.
pub const MAX_RESTARTS: usize = 3;

impl Cost<'_, '_> {
    fn values(&self, c: &[f64]) -> Vec<f64> {
        self.cal
            .params
            .iter()
            .zip(c)
            .map(|(p, &v)| match self.transform {
                Transform::Logistic => p.from_unit(logistic(v)),
                Transform::Unit => p.from_unit(v),
            })
            .collect()
    }
}

impl Cost<'_, '_> {
    /// Reserves up to `want` evaluation indices from the budget: the first index and how many
    /// were granted (fewer than `want` once the budget runs out; then it is marked exhausted).
    fn reserve(&self, want: usize) -> Result<(usize, usize), argmin::core::Error> {
        let mut s = self
            .shared
            .lock()
            .map_err(|_| argmin::core::Error::msg("lock"))?;
        let first = s.next;
        let granted = want.min(self.budget.saturating_sub(first));
        if granted < want {
            s.exhausted = true;
        }
        s.next += granted;
        Ok((first, granted))
    }

    /// Simulates the point `c` as evaluation `index`, touching nothing shared.
    fn simulate(&self, index: usize, c: &[f64]) -> (Evaluation, Result<Measured, CalibError>) {
        let x = self.values(c);
        let (res, wall_s) = Trace::evaluate(self.replay, self.cal, &x);
        let mut ev = Evaluation::new(index, x, &res, wall_s, "optimiser");
        if let Some(terms) = self.likelihood {
            ev.log_likelihood = likelihood::log_likelihood(terms, &ev);
        }
        (ev, res)
    }

    /// Writes an evaluation to the trace, updates the best and reports progress; returns its
    /// objective. Called in index order, so the trace and the best (first of equal objectives)
    /// do not depend on which simulation finished first.
    fn record(
        &self,
        ev: Evaluation,
        res: Result<Measured, CalibError>,
    ) -> Result<f64, argmin::core::Error> {
        let objective = ev.objective;
        let best = {
            let mut s = self
                .shared
                .lock()
                .map_err(|_| argmin::core::Error::msg("lock"))?;
            if let Err(e) = s.trace.write(&ev)
                && s.trace_error.is_none()
            {
                s.trace_error = Some(e);
            }
            if let Ok(m) = res
                && s.best
                    .as_ref()
                    .is_none_or(|(_, b)| m.objective < b.objective)
            {
                s.best = Some((ev.index, m));
            }
            s.evals.push(ev.clone());
            s.best.as_ref().map_or(FAILED_PENALTY, |(_, b)| b.objective)
        };
        (self.progress)(&ev, best);
        Ok(objective)
    }
}

impl CostFunction for Cost<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, c: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let (index, granted) = self.reserve(1)?;
        if granted == 0 {
            return Err(argmin::core::Error::msg(BUDGET_MSG));
        }
        let (ev, res) = self.simulate(index, c);
        self.record(ev, res)
    }

    /// A batch (the swarm's particles): the indices are the batch's order, the budget is cut
    /// at a fixed place in it (the first `granted` points), the simulations run in parallel
    /// and are recorded in index order. So which points are simulated, and the trace, do not
    /// depend on the thread count or on timing.
    fn bulk_cost<P>(&self, params: &[P]) -> Result<Vec<f64>, argmin::core::Error>
    where
        P: std::borrow::Borrow<Vec<f64>> + argmin::core::SyncAlias,
        f64: argmin::core::SendAlias,
        Self: argmin::core::SyncAlias,
    {
        let (first, granted) = self.reserve(params.len())?;
        let mut costs = Vec::with_capacity(granted);
        granava_core::solver::batch::run_ordered(
            granted,
            |k| self.simulate(first + k, params[k].borrow()),
            |_, (ev, res)| {
                costs.push(self.record(ev, res)?);
                Ok::<(), argmin::core::Error>(())
            },
        )?;
        if granted < params.len() {
            return Err(argmin::core::Error::msg(BUDGET_MSG));
        }
        Ok(costs)
    }
}

/// The optimiser's budget: `max_evaluations` (from `--max-evaluations`) or the file's; it must
/// cover the first step.
pub fn budget(cal: &Calibration, max_evaluations: Option<usize>) -> Result<usize, CalibError> {
    let o = &cal.file.optimiser;
    let budget = max_evaluations.unwrap_or(o.max_evaluations);
    let least = o.first_step(cal.params.len());
    if budget < least {
        return Err(invalid(
            &cal.path,
            format!(
                "--max-evaluations {budget} is too small: the optimiser's first step needs {least} simulations"
            ),
        ));
    }
    Ok(budget)
}

/// Runs the optimiser for at most `budget` simulations, each written to `trace` as it is
/// done. `progress` is called after every evaluation with it and the best objective so far.
pub fn run(
    cal: &Calibration,
    budget: usize,
    trace: &mut Trace,
    likelihood: Option<&[Term]>,
    progress: &Progress,
) -> Result<Outcome, CalibError> {
    let o = &cal.file.optimiser;
    let replay = trace.replay.clone();
    let shared = Mutex::new(Shared {
        next: 0,
        exhausted: false,
        trace,
        trace_error: None,
        evals: Vec::new(),
        best: None,
    });
    let t0 = Instant::now();
    let cost = Cost {
        cal,
        transform: match o.method {
            Method::NelderMead => Transform::Logistic,
            Method::ParticleSwarm => Transform::Unit,
        },
        budget,
        shared: &shared,
        likelihood,
        progress,
        replay: replay.as_deref(),
    };
    let result = match o.method {
        Method::NelderMead => nelder_mead(cal, cost, &shared),
        Method::ParticleSwarm => particle_swarm(cal, cost),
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
        return Err(sh.trace.error(e));
    }
    let mut evaluations = sh.evals;
    evaluations.sort_by_key(|e| e.index);
    let mut best = sh.best;
    // A replayed best lacks its outline's classes (not recorded): simulated again, the same
    // bits as the first time.
    if let Some((i, m)) = &mut best
        && m.classes.is_empty()
        && let Some(e) = evaluations.iter().find(|e| e.index == *i)
    {
        *m = cal.evaluate(&e.params)?;
    }
    Ok(Outcome {
        evaluations,
        best,
        stop,
        wall_s,
        geom: cal.site.geom.clone(),
        method: format!("{:?}", o.method),
    })
}

/// The particle swarm on the unit cube, for as many iterations as the budget allows.
fn particle_swarm(cal: &Calibration, cost: Cost<'_, '_>) -> Result<String, argmin::core::Error> {
    use rand::SeedableRng;
    let o = &cal.file.optimiser;
    let n = cal.params.len();
    let rng = rand::rngs::StdRng::seed_from_u64(o.seed);
    let solver =
        ParticleSwarm::new((vec![0.0; n], vec![1.0; n]), o.particles).with_rng_generator(rng);
    let iters = cost.budget.div_ceil(o.particles) as u64;
    Executor::new(cost, solver)
        .configure(|st| st.max_iters(iters))
        .run()
        .map(|r| format!("{}", r.state().get_termination_status()))
}

/// Nelder–Mead in logistic coordinates, restarted from the best point while that helps.
fn nelder_mead(
    cal: &Calibration,
    cost: Cost<'_, '_>,
    shared: &Mutex<Shared>,
) -> Result<String, argmin::core::Error> {
    let tol = cal.file.optimiser.tolerance;
    let best_of = |sh: &Mutex<Shared>| -> Option<(f64, Vec<f64>)> {
        let s = sh.lock().ok()?;
        let (i, m) = s.best.as_ref()?;
        let e = s.evals.iter().find(|e| e.index == *i)?;
        Some((m.objective, e.params.clone()))
    };
    let mut u0: Vec<f64> = cal.params.iter().map(|p| p.to_unit(p.start)).collect();
    let mut step = 0.2;
    let mut restarts = 0;
    loop {
        let before = best_of(shared).map_or(f64::INFINITY, |b| b.0);
        let status = NelderMead::new(simplex(&u0, step))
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
        // argmin's Nelder–Mead evaluates its whole first simplex without a way to stop (it
        // unwraps each cost): restart only while the budget holds one.
        let left = shared
            .lock()
            .map_or(0, |s| cost.budget.saturating_sub(s.next));
        if left < u0.len() + 1 {
            return Ok(format!(
                "{status}; the budget left ({left}) holds no new simplex"
            ));
        }
        if restarts >= MAX_RESTARTS || !(before - after > tol.max(1e-12)) {
            return Ok(if restarts == 0 {
                status
            } else {
                format!("{status} after {restarts} restarts")
            });
        }
        u0 = cal
            .params
            .iter()
            .zip(&x)
            .map(|(p, v)| p.to_unit(*v))
            .collect();
        step *= 0.5;
        restarts += 1;
    }
}

/// The simplex in logit coordinates: the start `u0` (unit cube) and one vertex per parameter
/// moved by `step` of its range (towards the far side when the start is near the upper bound).
fn simplex(u0: &[f64], step: f64) -> Vec<Vec<f64>> {
    let z0: Vec<f64> = u0.iter().map(|u| logit(*u, LOGIT_EPS_OPTIMISER)).collect();
    let mut simplex = vec![z0.clone()];
    for (k, u) in u0.iter().enumerate() {
        let u1 = if *u + step <= 0.95 {
            u + step
        } else {
            u - step
        };
        let mut z = z0.clone();
        z[k] = logit(u1, LOGIT_EPS_OPTIMISER);
        simplex.push(z);
    }
    simplex
}
