//! `report.md` of an ensemble: what was run and how, the failed members, the Monte Carlo error
//! of each probability map, and the list of outputs.

use std::fmt::Write as _;
use std::path::PathBuf;

use super::Ensemble;
use super::accum::Accum;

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

/// One row of the report's Monte Carlo error table: a probability map and its worst cell.
pub(super) struct SeLine {
    /// The probability, as `P(<field> > <value> <unit>)`.
    pub what: String,
    pub cells_any: usize,
    pub max_se: f64,
    pub max_pq: f64,
}

/// The text of `report.md`; `outputs` are the rasters and maps written, in that order.
/// Writing to a String cannot fail, hence `let _ =` on each `writeln!` here and below.
pub(super) fn text<'a>(
    ens: &Ensemble,
    acc: &Accum,
    info: &RunInfo,
    name: &str,
    se_lines: &[SeLine],
    outputs: impl Iterator<Item = &'a PathBuf>,
    runout_note: &str,
) -> String {
    let mut r = String::new();
    let _ = writeln!(r, "# Hazard ensemble: {name}\n");
    write_summary(&mut r, ens, acc, info);
    write_failed(&mut r, acc);
    write_mc_error(&mut r, ens.file.output.precision, acc.n_ok(), se_lines);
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
    let _ = writeln!(r, "- {}", crate::VERSION_LINE);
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

/// The first 20 failed members and their reasons (the rest are in `members.csv`).
fn write_failed(r: &mut String, acc: &Accum) {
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
}

/// The standard error of the probabilities, and the members needed for the target `eps`
/// (`output.precision`), at worst and per map.
fn write_mc_error(r: &mut String, eps: f64, n_ok: u64, se_lines: &[SeLine]) {
    let _ = writeln!(r, "\n## Monte Carlo error\n");
    let _ = writeln!(
        r,
        "Standard error of a probability p from n = {n_ok} members: √(p(1−p)/n) (`se_*` rasters). Members needed for a standard error of {eps} everywhere: p(1−p)/ε², **{} at p = 0.5** (the worst case); at the largest p(1−p) of each map:\n",
        (0.25 / (eps * eps)).ceil()
    );
    let _ = writeln!(
        r,
        "| map | cells with p > 0 | max standard error | max p(1−p) | members needed |"
    );
    let _ = writeln!(r, "|---|---|---|---|---|");
    for l in se_lines {
        let _ = writeln!(
            r,
            "| {} | {} | {:.4} | {:.4} | {} |",
            l.what,
            l.cells_any,
            l.max_se,
            l.max_pq,
            (l.max_pq / (eps * eps)).ceil()
        );
    }
}
