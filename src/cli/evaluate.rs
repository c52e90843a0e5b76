//! `granava evaluate MAP SITE`: a probability map scored against a site's observed outline
//! (`hazard::evaluate`), into an output folder of its own.

use std::io::Write as _;

use anyhow::Result;

use super::{EvaluateArgs, VERSION_LINE};
use crate::hazard::evaluate::{EvaluateRequest, Evaluation, evaluate, interval_words};
use crate::io::outdir;

pub(super) fn cmd_evaluate(a: EvaluateArgs, force: bool) -> Result<()> {
    // The map, its members.csv and the site are inputs: a folder holding one is refused.
    let mut inputs = vec![a.map.clone(), a.site.clone()];
    if let Some(dir) = a.map.parent() {
        inputs.push(dir.join(crate::hazard::evaluate::MEMBERS_CSV));
    }
    let out = outdir::prepare(&a.out, outdir::EVALUATE, force, &[], &inputs)?;
    let req = EvaluateRequest {
        map: &a.map,
        site: &a.site,
        out: &a.out,
        members: a.members,
        replicates: a.replicates,
        seed: a.seed,
    };
    let ev = evaluate(&req)?;
    out.write_manifest(VERSION_LINE)?;
    print_summary(&a, &ev);
    Ok(())
}

/// The AUROC with its interval, what it was computed over, and where the files are.
fn print_summary(a: &EvaluateArgs, ev: &Evaluation) {
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "{}: AUROC {:.4} (90 % interval {:.4} to {:.4}) against {} over N = {} members (from {})",
        a.map.display(),
        ev.auroc,
        ev.band.auroc.0,
        ev.band.auroc.1,
        a.site.display(),
        ev.members,
        ev.members_from
    );
    let _ = writeln!(
        so,
        "domain: {}: {} observed-affected and {} observed-unaffected cells; {} thresholds",
        ev.domain,
        ev.counts.n_positive(),
        ev.counts.n_negative(),
        ev.points.len()
    );
    let _ = writeln!(so, "interval: {}", interval_words(&ev.band));
    let names: Vec<String> = ev
        .files
        .iter()
        .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().to_string()))
        .collect();
    let _ = writeln!(so, "results in {} ({})", a.out.display(), names.join(", "));
}
