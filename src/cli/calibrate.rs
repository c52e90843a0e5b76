//! `granava calibrate`, and the calibration `granava hazard` runs first when its posterior is
//! missing or stale.

use std::io::Write as _;
use std::path::Path;

use anyhow::{Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use super::CalibrateArgs;
use crate::VERSION_LINE;

/// Makes sure the posterior `csv` is the one `calib` writes: reuses it when the resolved
/// calibration beside it matches `calib` as it resolves now, else runs the calibration into
/// the CSV's folder (not from a shard: parallel shards would race on that folder).
pub(super) fn ensure_posterior(
    calib: &Path,
    csv: &Path,
    is_shard: bool,
    quiet: bool,
    force: bool,
) -> Result<()> {
    use crate::calibrate::{self, Calibration};
    let cal = Calibration::load(calib)?;
    if cal.file.bayes.is_none() {
        bail!(
            "{}: `posterior.calibration` names a calibration without a [bayes] section, which writes no posterior; add [bayes] to it or drop `calibration`",
            calib.display()
        );
    }
    let dir = csv.parent().unwrap_or(Path::new("."));
    if csv.file_name()
        != Some(std::ffi::OsStr::new(
            crate::calibrate::bayes::POSTERIOR_FILE,
        ))
    {
        bail!(
            "`posterior.csv` = {} with `posterior.calibration`: the calibration writes {}, so name that file",
            csv.display(),
            crate::calibrate::bayes::POSTERIOR_FILE
        );
    }
    let current = std::fs::read_to_string(dir.join(calibrate::RESOLVED_FILE)).ok();
    let wanted = calibrate::resolved_toml(&cal, VERSION_LINE);
    let mut so = std::io::stdout().lock();
    if csv.is_file() && current.as_deref() == Some(wanted.as_str()) {
        let _ = writeln!(
            so,
            "posterior: {} (made by {}, unchanged)",
            csv.display(),
            calib.display()
        );
        return Ok(());
    }
    let why = if csv.is_file() {
        "was made by a different calibration"
    } else {
        "does not exist yet"
    };
    if is_shard {
        bail!(
            "the posterior {} {why}; run `granava calibrate {} --out {}` once before the shards",
            csv.display(),
            calib.display(),
            dir.display()
        );
    }
    let _ = writeln!(
        so,
        "posterior: {} {why}; calibrating first with {}",
        csv.display(),
        calib.display()
    );
    drop(so);
    cmd_calibrate(
        CalibrateArgs {
            calib: calib.to_path_buf(),
            out: dir.to_path_buf(),
            max_evaluations: None,
            resume: false,
        },
        quiet,
        force,
    )?;
    if !csv.is_file() {
        bail!(
            "the calibration {} did not write {}",
            calib.display(),
            csv.display()
        );
    }
    Ok(())
}

pub(super) fn cmd_calibrate(a: CalibrateArgs, quiet: bool, force: bool) -> Result<()> {
    use crate::calibrate::{self, Calibration, Evaluation};
    let cal = Calibration::load(&a.calib)?;
    super::warn_all(&cal.base.warnings);
    super::warn_all(cal.emulator_time_warning(a.max_evaluations).as_slice());
    let pb = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(cal.simulation_budget(a.max_evaluations) as u64)
    };
    pb.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let progress = |e: &Evaluation, best: f64| {
        pb.inc(1);
        pb.set_message(format!(
            "{} J = {:.4} (best {best:.4})",
            e.phase, e.objective
        ));
    };
    let records = a.out.join(calibrate::RECORDS_FILE);
    refuse_discarding_records(&a, &records, force)?;
    let again = format!(
        "granava calibrate {} --out {} --resume{}",
        a.calib.display(),
        a.out.display(),
        a.max_evaluations
            .map_or(String::new(), |n| format!(" --max-evaluations {n}"))
    );
    let _plan = crate::io::interrupt::plan(None, move || {
        // Each evaluation is one flushed line after the header.
        let done =
            std::fs::read_to_string(&records).map_or(0, |t| t.lines().count().saturating_sub(1));
        format!(
            "the {done} evaluations done are kept in {}; carry on with: {again}",
            records.display()
        )
    });
    let res = calibrate::run_resumable(
        &cal,
        &a.out,
        a.max_evaluations,
        VERSION_LINE,
        &progress,
        force,
        a.resume,
    );
    pb.finish_and_clear();
    let res = res?;
    if a.resume {
        let mut se = std::io::stderr().lock();
        let _ = if res.resumed == 0 {
            writeln!(
                se,
                "warning: --resume: no evaluations of an interrupted calibration in {} to resume from; every simulation was run",
                a.out.display()
            )
        } else {
            writeln!(
                se,
                "resumed: {} evaluations replayed from {}",
                res.resumed,
                a.out.join(calibrate::RECORDS_FILE).display()
            )
        };
    }
    super::warn_all(&calibrate::run_warnings(&res.outcome.evaluations));
    print_calibration(&a, &cal, &res);
    Ok(())
}

/// An interrupted calibration (its record of evaluations and no completeness marker) is
/// minutes or hours of simulations: a rerun without `--resume` refuses to throw it away
/// unless `--force`, and then says it does.
fn refuse_discarding_records(a: &CalibrateArgs, records: &Path, force: bool) -> Result<()> {
    let finished = a.out.join(crate::io::outdir::MANIFEST_FILE).is_file();
    if a.resume || finished || !records.is_file() {
        return Ok(());
    }
    // Each evaluation is one line after the header.
    let done = std::fs::read_to_string(records).map_or(0, |t| t.lines().count().saturating_sub(1));
    if !force {
        bail!(
            "{} holds {} evaluations of an interrupted calibration ({}). Pass --resume to carry on from them, or --force to discard them and start again",
            a.out.display(),
            done,
            records.display()
        );
    }
    super::warn_all(&[format!(
        "--force: discarding the {done} evaluations of an interrupted calibration in {} and starting again",
        records.display()
    )]);
    Ok(())
}

/// The summary of a calibration on stdout: counts, the best run, the posterior, the files.
fn print_calibration(
    a: &CalibrateArgs,
    cal: &crate::calibrate::Calibration,
    r: &crate::calibrate::CalibResult,
) {
    let res = &r.outcome;
    let mut so = std::io::stdout().lock();
    let failed = res.evaluations.iter().filter(|e| !e.ok()).count();
    let _ = writeln!(
        so,
        "{}: {} simulations ({failed} failed) in {:.1} s; {}",
        a.calib.display(),
        res.evaluations.len(),
        res.wall_s,
        res.stop
    );
    match res.best_evaluation() {
        Some(b) => {
            let vals: Vec<String> = cal
                .params
                .iter()
                .zip(&b.params)
                .map(|(p, v)| format!("{} = {v:.5}", p.name))
                .collect();
            let _ = writeln!(
                so,
                "best (evaluation {}): {}; objective {:.5}",
                b.index,
                vals.join(", "),
                b.objective
            );
        }
        None => {
            let _ = writeln!(so, "no simulation succeeded; see trace.csv for why");
        }
    }
    let on_ridge = |n: &str| r.bayes.as_ref().is_some_and(|b| b.on_ridge(n));
    for p in r.bayes.iter().flat_map(|b| &b.summary) {
        let _ = writeln!(
            so,
            "posterior {}: median {:.5}, 90 % interval [{:.5}, {:.5}], R-hat {:.3}, ESS bulk {:.0} / tail {:.0}{}",
            p.name,
            p.median,
            p.q05,
            p.q95,
            p.rhat,
            p.ess_bulk,
            p.ess_tail,
            match (p.constrained, p.moved()) {
                (true, _) => String::new(),
                (false, true) => format!(
                    "; MOVED {:+.1} prior sd by these observations, not narrowed",
                    p.shift_sd
                ),
                (false, false) if on_ridge(&p.name) => {
                    "; NOT CONSTRAINED alone, on a ridge (below)".into()
                }
                (false, false) => "; NOT CONSTRAINED by these observations".into(),
            } + match p.against {
                Some(crate::calibrate::bayes::Bound::Upper) => "; against its upper bound",
                Some(crate::calibrate::bayes::Bound::Lower) => "; against its lower bound",
                None => "",
            }
        );
    }
    for rd in r.bayes.iter().flat_map(|b| &b.ridges) {
        let _ = writeln!(
            so,
            "ridge: {}",
            crate::calibrate::bayes::report::ridge_text(rd)
        );
    }
    let _ = writeln!(
        so,
        "results in {} ({})",
        a.out.display(),
        r.files.join(", ")
    );
    // The predictive check last, where a user's eye lands.
    if let Some(b) = &r.bayes {
        use crate::calibrate::bayes::ppc;
        let _ = writeln!(so, "{}", b.discrepancy.text(b.ppc_runs));
        if let Some(j) = &b.ppc_joint {
            let bad = b.ppc.iter().filter(|c| c.consistent == Some(false)).count();
            let _ = writeln!(
                so,
                "predictive check: {} of {} observations outside, joint p = {:.3} ({} re-run draws)",
                bad,
                b.ppc.len(),
                j.p_value,
                j.runs
            );
        }
        drop(so);
        super::warn_all(&b.noise_warnings);
        super::warn_all(&crate::calibrate::bayes::report::emulator_warnings(&b.fits));
        super::warn_all(&ppc::warnings(&b.ppc, b.ppc_joint.as_ref()));
        super::warn_all(&b.discrepancy.bound_warnings());
    }
}
