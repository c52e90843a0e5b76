//! `report.md` of an ensemble: what was run and how, warnings about its configuration, what
//! the posterior draws are worth, the failed members and whether failure depends on the
//! inputs, the Wilson interval of each probability map, and the list of outputs.

use std::fmt::Write as _;
use std::path::PathBuf;

use super::Ensemble;
use super::accum::{Accum, MemberRow};
use super::posterior::{Conditioning, effective_members};
use super::stats::{MannWhitney, mann_whitney};
use granava_core::numfmt::shortest;

/// Family-wise level of the failure-dependence tests (Bonferroni over the parameters).
pub const FAILURE_TEST_LEVEL: f64 = 0.05;

/// How the members were run (for the report; never used by the maps).
#[derive(Clone, Debug, Default)]
pub struct RunInfo {
    /// Wall time of this command (s) and members it ran, if it ran members.
    pub wall_s: Option<f64>,
    pub ran: usize,
    pub resumed: usize,
    pub threads: usize,
    /// Parts merged (0: one unsharded run).
    pub parts: usize,
    pub peak_rss_mib: Option<f64>,
}

/// One row of the report's interval table: a probability map and its widest interval.
pub(super) struct IntervalLine {
    /// The probability, as `P(<field> > <value> <unit>)`.
    pub what: String,
    pub cells_any: usize,
    /// p̂ and its interval at the cell of the widest interval, and that cell's centre (m).
    pub widest_p: f64,
    pub widest: (f64, f64),
    pub widest_xy: (f64, f64),
    pub max_pq: f64,
}

/// The text of `report.md`; `outputs` are the rasters and maps written, in that order.
/// Writing to a String cannot fail, hence `let _ =` on each `writeln!` here and below.
pub(super) fn text<'a>(
    ens: &Ensemble,
    acc: &Accum,
    info: &RunInfo,
    name: &str,
    ci_lines: &[IntervalLine],
    outputs: impl Iterator<Item = &'a PathBuf>,
    runout_note: &str,
) -> String {
    let mut r = String::new();
    let _ = writeln!(r, "# Hazard ensemble: {name}\n");
    if let Some(w) = ens.misfit_warning() {
        let _ = writeln!(r, "**WARNING (MISFIT): {w}.**\n");
    }
    write_summary(&mut r, ens, acc, info);
    write_warnings(&mut r, ens, acc);
    write_posterior(&mut r, ens, acc);
    write_failed(&mut r, ens, acc);
    write_mc_error(&mut r, ens, acc.n_ok(), ci_lines);
    let _ = writeln!(r, "\n## Outputs\n");
    for p in outputs {
        if let Some(n) = p.file_name() {
            let _ = writeln!(r, "- `{}`", n.to_string_lossy());
        }
    }
    let _ = writeln!(r, "- `members.csv`, `ensemble.resolved.toml`");
    let _ = writeln!(r, "\n{runout_note}");
    let _ = writeln!(
        r,
        "\nPercentile maps come from fixed log histograms (20 bins per decade, from 0.01 m, 0.1 m/s or 0.01 kPa); 0 where the percentile lies below that floor."
    );
    r
}

/// The list at the top: version, files, members, design, inputs, posterior, parts, timings.
fn write_summary(r: &mut String, ens: &Ensemble, acc: &Accum, info: &RunInfo) {
    let f = &ens.file;
    let n_ok = acc.n_ok();
    let _ = writeln!(r, "- {}", granava_core::VERSION_LINE);
    let _ = writeln!(
        r,
        "- ensemble: `{}` (config hash `{:016x}`)",
        ens.path.display(),
        ens.hash
    );
    let _ = writeln!(r, "- scene: `{}`", ens.base.path.display());
    let _ = writeln!(
        r,
        "- members: {} requested, {} done: **{n_ok} ok, {} failed** (failed members are left out: every probability is a count over the {n_ok} successful members)",
        f.members,
        acc.rows.len(),
        acc.n_failed()
    );
    let _ = writeln!(r, "- design: {:?}, seed {}", f.design, f.seed);
    for inp in &f.inputs {
        let _ = writeln!(r, "- input `{}`: {:?}", inp.name, inp.dist);
    }
    if let Some(p) = &ens.posterior {
        let _ = writeln!(
            r,
            "- posterior: `{}` ({} draws; columns {})",
            p.path.display(),
            p.rows.len(),
            p.names.join(", ")
        );
    }
    if info.parts > 0 {
        let _ = writeln!(r, "- merged from {} parts", info.parts);
    }
    let total_wall: f64 = acc.rows.values().map(|r| r.wall_s).sum();
    if let Some(w) = info.wall_s {
        let _ = writeln!(
            r,
            "- this run: {} members in {w:.1} s on {} threads ({:.0} members/hour){}",
            info.ran,
            info.threads,
            info.ran as f64 / w.max(1e-9) * 3600.0,
            if info.resumed > 0 {
                format!("; {} members resumed from a checkpoint", info.resumed)
            } else {
                String::new()
            }
        );
    }
    let _ = writeln!(
        r,
        "- sum of member wall times: {total_wall:.1} s ({:.0} members per core-hour)",
        acc.rows.len() as f64 / total_wall.max(1e-9) * 3600.0
    );
    if let Some(m) = info.peak_rss_mib {
        let _ = writeln!(
            r,
            "- peak memory (VmHWM): {m:.0} MiB; counters {:.1} MiB",
            acc.counter_bytes() as f64 / 1048576.0
        );
    }
}

/// Warnings about the configuration (also printed by the command): inputs the posterior's
/// calibration held fixed, more members than the posterior's ESS.
fn write_warnings(r: &mut String, ens: &Ensemble, acc: &Accum) {
    let mut w = ens.warnings(acc.rows.len());
    w.extend(super::run::member_warnings(&acc.rows));
    if w.is_empty() {
        return;
    }
    let _ = writeln!(r, "\n## Warnings\n");
    for l in w {
        let _ = writeln!(r, "- **warning:** {l}");
    }
}

/// What the posterior's draws are worth: rows used, ESS per column, the effective number of
/// members, and what the posterior was conditioned on.
fn write_posterior(r: &mut String, ens: &Ensemble, acc: &Accum) {
    let (Some(p), Some(e)) = (&ens.posterior, &ens.posterior_ess) else {
        return;
    };
    let mut used: Vec<usize> = acc.rows.values().filter_map(|m| m.posterior_row).collect();
    used.sort_unstable();
    used.dedup();
    let _ = writeln!(r, "\n## Posterior draws\n");
    let _ = writeln!(
        r,
        "{} members took {} distinct rows of the {} in the posterior ({} chains). Draws of a Markov chain are autocorrelated; their effective sample size (ESS, rank-normalised split chains, Vehtari et al. 2021) is what they are worth as independent draws:\n",
        acc.rows.len(),
        used.len(),
        p.rows.len(),
        e.chains
    );
    let _ = writeln!(r, "| parameter | bulk ESS | tail ESS |");
    let _ = writeln!(r, "|---|---|---|");
    for (n, (b, t)) in p.names.iter().zip(&e.per_param) {
        let _ = writeln!(r, "| `{n}` | {b:.0} | {t:.0} |");
    }
    let n_ok = acc.n_ok() as f64;
    match e.min() {
        Some(m) => {
            let _ = writeln!(
                r,
                "\nWith n = {n_ok} successful members drawn from draws worth E = {m:.0} (the smallest ESS above), the parameter-driven part of a map's Monte Carlo variance is about σ²(1/n + 1/E): the effective number of members for it is **n·E/(n + E) = {:.1}** (≤ min(n, E)). The Wilson intervals below use it as their number of trials: right where a map's spread comes from the posterior parameters, conservative (too wide) where it comes from the [[input]]s alone.",
                effective_members(n_ok, m)
            );
        }
        None => {
            let _ = writeln!(
                r,
                "\nNo column has a defined ESS (constant columns or chains shorter than 4 draws): the intervals use the {n_ok} successful members."
            );
        }
    }
    match &ens.conditioning {
        Some(Conditioning::Known {
            calibration,
            mismatches,
            ..
        }) if mismatches.is_empty() => {
            let _ = writeln!(
                r,
                "\nConditioning: every [[input]] is free in the calibration `{}` or absent from it; nothing the posterior held fixed is varied.",
                calibration.display()
            );
        }
        Some(Conditioning::Unknown(why)) => {
            let _ = writeln!(
                r,
                "\nConditioning: not checked ({why}); make sure no [[input]] varies a value the calibration held fixed."
            );
        }
        _ => {}
    }
}

/// The first 20 failed members and their reasons (the rest are in `members.csv`), and whether
/// failure depends on a parameter.
fn write_failed(r: &mut String, ens: &Ensemble, acc: &Accum) {
    let n_failed = acc.n_failed();
    if n_failed == 0 {
        return;
    }
    let _ = writeln!(r, "\n## Failed members\n");
    for row in acc.rows.values().filter(|r| !r.ok()).take(20) {
        let _ = writeln!(r, "- member {}: {}", row.member, row.reason);
    }
    if n_failed > 20 {
        let _ = writeln!(r, "- … ({} more in members.csv)", n_failed - 20);
    }
    let all = acc.n_ok() + n_failed;
    let _ = writeln!(
        r,
        "\nWith {n_failed} of {all} members failed, each probability map estimates P(exceedance | the run succeeds), k/{}. Whatever the failed members would have done, the share of all {all} members that exceed lies in [k/{all}, (k + {n_failed})/{all}] per cell: the `bound_low_*` and `bound_high_*` rasters, a band {:.4} wide everywhere.",
        acc.n_ok(),
        n_failed as f64 / all as f64
    );
    let rows: Vec<&MemberRow> = acc.rows.values().collect();
    let tests = failure_dependence(&ens.param_names, &rows);
    let _ = writeln!(r, "\n{}", failure_verdict(&tests, acc.n_ok()));
}

/// One parameter's Mann–Whitney test of failed against successful members.
pub struct FailureTest {
    pub name: String,
    pub test: MannWhitney,
    /// Medians among the failed and the successful members.
    pub median_failed: f64,
    pub median_ok: f64,
}

/// Per parameter (the members' `params`, named by `names`), the Mann–Whitney test of its
/// values among failed against successful members; empty when either group is.
pub fn failure_dependence(names: &[String], rows: &[&MemberRow]) -> Vec<FailureTest> {
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    names
        .iter()
        .enumerate()
        .filter_map(|(k, name)| {
            let (ok, failed): (Vec<&&MemberRow>, Vec<&&MemberRow>) =
                rows.iter().partition(|r| r.ok());
            let a: Vec<f64> = failed
                .iter()
                .filter_map(|r| r.params.get(k).copied())
                .collect();
            let b: Vec<f64> = ok.iter().filter_map(|r| r.params.get(k).copied()).collect();
            let test = mann_whitney(&a, &b)?;
            Some(FailureTest {
                name: name.clone(),
                test,
                median_failed: median(a),
                median_ok: median(b),
            })
        })
        .collect()
}

/// The plain-words verdict on the tests: which parameters failure depends on (p below
/// [`FAILURE_TEST_LEVEL`] over the number of tests) and where that biases the map, or that
/// there is no evidence of it (and whether the test could have seen one).
pub fn failure_verdict(tests: &[FailureTest], n_ok: u64) -> String {
    if tests.is_empty() {
        return "No test of whether failure depends on the inputs: no member has parameters."
            .into();
    }
    let level = FAILURE_TEST_LEVEL / tests.len() as f64;
    let mut s = format!(
        "Does failure depend on the inputs? Mann–Whitney U of each parameter, failed against the {n_ok} successful members (two-sided; a dependence is claimed below p = {} = {FAILURE_TEST_LEVEL}/{}, Bonferroni):\n\n| parameter | median failed | median ok | U | p |\n|---|---|---|---|---|\n",
        shortest(level),
        tests.len()
    );
    for t in tests {
        let _ = writeln!(
            s,
            "| `{}` | {} | {} | {} | {:.3e}{} |",
            t.name,
            shortest(t.median_failed),
            shortest(t.median_ok),
            t.test.u,
            t.test.p,
            if t.test.exact { " (exact)" } else { "" }
        );
    }
    let dep: Vec<&FailureTest> = tests.iter().filter(|t| t.test.p < level).collect();
    s.push('\n');
    if dep.is_empty() {
        s += "**No evidence that failures depend on the inputs.**";
        if tests.iter().all(|t| t.test.p_min >= level) {
            s += &format!(
                " (Too few failures for the test to show one: the smallest p these group sizes can give is {:.3}.)",
                tests[0].test.p_min
            );
        }
    } else {
        for t in dep {
            let (hl, side) = if t.test.a_larger {
                ("high", "low")
            } else {
                ("low", "high")
            };
            let _ = writeln!(
                s,
                "**Failures depend on `{}` (p = {:.3e})**: the map is biased where `{}` is {hl}: members with {hl} values fail more often and are left out, so the probabilities lean towards what {side} values do.",
                t.name, t.test.p, t.name
            );
        }
    }
    s
}

/// The Wilson interval of each probability map at its widest cell, and the members needed for
/// the target standard error `output.precision`, at worst and per map.
fn write_mc_error(r: &mut String, ens: &Ensemble, n_ok: u64, lines: &[IntervalLine]) {
    let eps = ens.file.output.precision;
    let level = ens.file.output.ci_level;
    let n_w = ens.interval_n(n_ok);
    let _ = writeln!(r, "\n## Monte Carlo error\n");
    let trials = if ens.posterior.is_some() && n_w < n_ok as f64 {
        format!(
            "n = {n_w:.1} (the effective number of members, see above; p̂ counts over the {n_ok} successful members)"
        )
    } else {
        format!("n = {n_ok} successful members")
    };
    let _ = writeln!(
        r,
        "Each probability p̂ = k/n comes with its {} % Wilson score interval per cell (`ci_low_*`, `ci_high_*` rasters; level `output.ci_level`), over {trials}: (p̂ + z²/2n ± z√(p̂(1−p̂)/n + z²/4n²))/(1 + z²/n). Unlike √(p̂(1−p̂)/n), which is 0 where p̂ is 0 or 1, it is nonzero there: at p̂ = 0 its upper end is z²/(n + z²) = {:.4}. Members needed for a standard error of {eps} everywhere: p(1−p)/ε², **{} at p = 0.5** (the worst case); at the largest p(1−p) of each map:\n",
        shortest(100.0 * level),
        granava_core::diagnostics::wilson(0.0, n_w, granava_core::diagnostics::z_of_level(level)).1,
        (0.25 / (eps * eps)).ceil()
    );
    let (resolved, text) = ens.lowest_contour(n_ok);
    let _ = writeln!(
        r,
        "{}\n",
        if resolved {
            format!("Contours: {text}.")
        } else {
            format!("**Contours: {text}.**")
        }
    );
    let _ = writeln!(
        r,
        "| map | cells with p > 0 | widest interval | p̂ there | at (x, y) m | max p(1−p) | members needed |"
    );
    let _ = writeln!(r, "|---|---|---|---|---|---|---|");
    for l in lines {
        let _ = writeln!(
            r,
            "| {} | {} | [{:.4}, {:.4}] | {:.4} | ({:.1}, {:.1}) | {:.4} | {} |",
            l.what,
            l.cells_any,
            l.widest.0,
            l.widest.1,
            l.widest_p,
            l.widest_xy.0,
            l.widest_xy.1,
            l.max_pq,
            (l.max_pq / (eps * eps)).ceil()
        );
    }
}
