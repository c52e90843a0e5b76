//! `granava coverage`: the simulation-based calibration of a Bayesian calibration file.

use std::io::Write as _;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};

use super::CoverageArgs;
use crate::coverage::{self, Status, Study};
use crate::io::outdir;

pub(super) fn cmd_coverage(a: CoverageArgs, quiet: bool, force: bool) -> Result<()> {
    let study = Study::load(&a.coverage)?;
    // The replicates/ folder is what resumes: only the top-level results are cleared.
    let out = outdir::prepare(
        &a.out,
        outdir::COVERAGE,
        force,
        &[],
        std::slice::from_ref(&a.coverage),
    )?;
    let n = study.replicates(a.replicates);
    let pb = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(n as u64)
    };
    pb.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} replicates, ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let failed = AtomicUsize::new(0);
    let res = coverage::run(&study, &a.out, a.replicates, &|rec| {
        pb.inc(1);
        if rec.status == Status::Failed {
            let f = failed.fetch_add(1, Ordering::Relaxed) + 1;
            pb.set_message(format!("({f} failed)"));
        }
    });
    pb.finish_and_clear();
    let res = res?;
    out.write_manifest(crate::VERSION_LINE)?;
    let ok = res
        .records
        .iter()
        .filter(|r| r.status == Status::Ok)
        .count();
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "{}: {} replicates ({ok} ok, {} failed; {} run now, {} resumed) in {:.1} s",
        a.coverage.display(),
        res.records.len(),
        res.records.len() - ok,
        res.ran,
        res.resumed,
        res.wall_s
    );
    let _ = writeln!(
        so,
        "results in {} ({}, replicates/)",
        a.out.display(),
        res.files.join(", ")
    );
    Ok(())
}
