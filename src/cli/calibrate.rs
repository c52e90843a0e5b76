//! `granava calibrate`, and the calibration `granava hazard` runs first when its posterior is
//! missing or stale.

use std::io::Write as _;
use std::path::Path;

use anyhow::{Context, Result, bail};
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
    if csv.file_name() != Some(std::ffi::OsStr::new(crate::bayes::POSTERIOR_FILE)) {
        bail!(
            "`posterior.csv` = {} with `posterior.calibration`: the calibration writes {}, so name that file",
            csv.display(),
            crate::bayes::POSTERIOR_FILE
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
        },
        quiet,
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

pub(super) fn cmd_calibrate(a: CalibrateArgs, quiet: bool) -> Result<()> {
    use crate::calibrate::{self, Calibration};
    let cal = Calibration::load(&a.calib)?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("creating the output directory {}", a.out.display()))?;
    // A failed calibration must not leave an older result looking current.
    for stale in [
        calibrate::BEST_FILE,
        calibrate::REPORT_FILE,
        calibrate::RESOLVED_FILE,
        crate::bayes::POSTERIOR_FILE,
    ] {
        let p = a.out.join(stale);
        if p.exists() {
            std::fs::remove_file(&p)
                .with_context(|| format!("removing the old {}", p.display()))?;
        }
    }
    let opt_budget = a
        .max_evaluations
        .unwrap_or(cal.file.optimiser.max_evaluations);
    let budget = match &cal.file.bayes {
        None => opt_budget,
        Some(b) => (if cal.has_optimiser { opt_budget } else { 0 }) + b.design + b.active + b.rerun,
    };
    let pb = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(budget as u64)
    };
    pb.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let progress = |e: &calibrate::Evaluation, best: f64| {
        pb.inc(1);
        pb.set_message(format!(
            "{} J = {:.4} (best {best:.4})",
            e.phase, e.objective
        ));
    };
    let trace = a.out.join(calibrate::TRACE_FILE);
    let (res, bayes) = match &cal.file.bayes {
        Some(_) => {
            let r = crate::bayes::run(&cal, &a.out, a.max_evaluations, &progress);
            pb.finish_and_clear();
            let b = r?;
            (b.outcome.clone(), Some(b))
        }
        None => {
            let r = cal.run(&trace, a.max_evaluations, &progress);
            pb.finish_and_clear();
            (r?, None)
        }
    };
    match &bayes {
        Some(b) => crate::bayes::write_outputs(&cal, b, &a.out, VERSION_LINE)?,
        None => calibrate::write_outputs(&cal, &res, &a.out, VERSION_LINE)?,
    }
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
    if let Some(b) = &bayes {
        for p in &b.summary {
            let _ = writeln!(
                so,
                "posterior {}: median {:.5}, 90 % interval [{:.5}, {:.5}], R-hat {:.3}, ESS {:.0}{}",
                p.name,
                p.median,
                p.q05,
                p.q95,
                p.rhat,
                p.ess,
                if p.constrained {
                    ""
                } else {
                    "; NOT CONSTRAINED by these observations"
                }
            );
        }
    }
    let _ = writeln!(
        so,
        "results in {} (trace.csv, best.toml, report.md, objective.png, best_map.png{})",
        a.out.display(),
        if bayes.is_some() {
            ", posterior.csv, sobol.csv, emulator.csv, corner.png"
        } else {
            ""
        }
    );
    Ok(())
}
