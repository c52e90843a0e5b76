//! `granava hazard` (an ensemble, whole or one shard of it) and `granava merge` (shards'
//! partial files into the maps).

use std::io::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use super::calibrate::ensure_posterior;
use super::{HazardArgs, MergeArgs, parse_shard, warn_all};
use crate::hazard::{Ensemble, accum, maps, merge, run};
use crate::io::{self, interrupt, outdir};

pub(super) fn cmd_hazard(a: HazardArgs, quiet: bool, force: bool) -> Result<()> {
    let shard = a.shard.as_deref().map(parse_shard).transpose()?;
    if let Some((calib, csv)) = crate::hazard::posterior_source(&a.ensemble)? {
        // Before calibrating: the maps' folder cannot be the posterior's (a calibration's
        // results), and finding that out after the calibration wastes it.
        let same = |p: &Path| {
            p.canonicalize()
                .or_else(|_| std::path::absolute(p))
                .unwrap_or_else(|_| p.to_path_buf())
        };
        let post_dir = csv.parent().unwrap_or(Path::new("."));
        if same(&a.out) == same(post_dir) {
            bail!(
                "--out {} is the folder of the posterior {} that the calibration {} writes and the maps are drawn from; give the maps a folder of their own (e.g. --out {})",
                a.out.display(),
                csv.display(),
                calib.display(),
                post_dir.join("hazard").display()
            );
        }
        ensure_posterior(&calib, &csv, shard.is_some(), quiet, force)?;
    }
    let ens = Ensemble::load(&a.ensemble, a.members)?;
    check_misfit(&ens, a.accept_misfit)?;
    warn_all(&ens.base.warnings);
    warn(&ens, ens.members());
    if let Some((_, n)) = shard
        && n > ens.members()
    {
        bail!(
            "--shard K/{n}: more shards than the {} members",
            ens.members()
        );
    }
    let out = prepare_out(&ens, &a, shard, force)?;
    let ckpt = a.out.join(run::checkpoint_name(shard));
    let again = resume_command(&a, shard);
    let res = {
        let (c, again) = (ckpt.clone(), again.clone());
        let _plan = interrupt::plan(
            Some(format!(
                "finishing the members under way, then writing them to the checkpoint {}",
                ckpt.display()
            )),
            move || {
                if c.is_file() {
                    format!(
                        "the checkpoint {} keeps the {} members of its last write (every output.checkpoint_every members); carry on with: {again}",
                        c.display(),
                        run::CHECKPOINTED.load(Ordering::SeqCst)
                    )
                } else {
                    "no checkpoint was written yet, so nothing was kept; run the command again"
                        .into()
                }
            },
        );
        run_members(&ens, &a, shard, quiet)?
    };
    if res.interrupted {
        return Err(interrupt::Interrupted(format!(
            "{} members done ({} of them run now) are kept in the checkpoint {}; carry on with: {again}",
            res.accum.rows.len(),
            res.ran,
            res.checkpoint.display()
        ))
        .into());
    }
    if res.stopped {
        bail!(
            "stopped after {} members ({} set); {} members done are in the checkpoint {}: rerun with --resume",
            res.ran,
            run::STOP_AFTER_ENV,
            res.accum.rows.len(),
            res.checkpoint.display()
        );
    }
    warn_all(&run::member_warnings(&res.accum.rows));
    match (shard, out) {
        (Some((k, n)), _) => write_shard(&ens, &a, &res, (k, n)),
        (None, Out::Whole(prep)) => write_whole(&ens, &a, &res, &prep),
        (None, Out::Shard(_)) => unreachable!("a whole ensemble always prepares its folder"),
    }
}

/// The command that carries on from this run's checkpoint.
fn resume_command(a: &HazardArgs, shard: Option<(usize, usize)>) -> String {
    let mut s = format!(
        "granava hazard {} --out {} --resume",
        shell_word(&a.ensemble.display().to_string()),
        shell_word(&a.out.display().to_string())
    );
    if let Some((k, n)) = shard {
        s += &format!(" --shard {k}/{n}");
    }
    if let Some(m) = a.members {
        s += &format!(" --members {m}");
    }
    s
}

/// `w` as one word of a shell command (quoted when it holds more than plain path characters).
fn shell_word(w: &str) -> String {
    if !w.is_empty()
        && w.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@".contains(c))
    {
        w.to_string()
    } else {
        format!("'{}'", w.replace('\'', "'\\''"))
    }
}

/// The output folder of a hazard run, held while it runs: a whole ensemble's, prepared and
/// locked; a shard's own lock in the folder the shards share.
enum Out {
    Whole(outdir::Prepared),
    Shard(#[allow(dead_code)] outdir::Lock),
}

/// Refuses, before any member runs, a posterior whose calibration could not fit its
/// observations, unless `accept` (`--accept-misfit`); then warns. `--accept-misfit` with
/// nothing to accept is a note.
fn check_misfit(ens: &Ensemble, accept: bool) -> Result<()> {
    match (ens.misfit_warning(), accept) {
        (Some(w), false) => bail!(
            "{}: {w}.\nNothing was run. Fix the calibration, or pass --accept-misfit to draw the map anyway (its report.md then carries this warning at its top)",
            ens.path.display()
        ),
        (Some(w), true) => warn_all(&[format!("MISFIT accepted (--accept-misfit): {w}")]),
        (None, true) => warn_all(&[
            "--accept-misfit: the posterior's predictive check found no misfit; nothing to accept"
                .into(),
        ]),
        (None, false) => {}
    }
    Ok(())
}

/// Clears the output folder before the members run. A whole ensemble takes the folder over
/// ([`outdir::prepare`]; `--resume` keeps its checkpoint). A shard shares the folder with the
/// other shards, so it locks only itself and removes only its own part and checkpoint
/// (keeping them with `--resume`). With `--resume` and nothing to resume from, says so;
/// without it, a checkpoint there (hours of members, maybe) is refused unless `--force`.
fn prepare_out(
    ens: &Ensemble,
    a: &HazardArgs,
    shard: Option<(usize, usize)>,
    force: bool,
) -> Result<Out> {
    let ckpt = run::checkpoint_name(shard);
    let ckpt_path = a.out.join(&ckpt);
    if !a.resume && ckpt_path.is_file() {
        let what = match accum::read_part(&ckpt_path) {
            Ok(p) => format!(
                " ({} of {} members done, of {})",
                p.header.rows.len(),
                p.header.range[1] - p.header.range[0],
                p.header.ensemble
            ),
            Err(_) => String::new(),
        };
        if !force {
            bail!(
                "{} holds the checkpoint {ckpt} of an unfinished run{what}. Pass --resume to carry on from it, or --force to discard it and start again",
                a.out.display()
            );
        }
        warn_all(&[format!(
            "--force: discarding the checkpoint {}{what} and starting again",
            ckpt_path.display()
        )]);
    }
    if a.resume {
        let part = shard.map(|(k, n)| run::part_name(k, n));
        let found = a.out.join(&ckpt).is_file() || part.is_some_and(|p| a.out.join(p).is_file());
        if !found {
            warn_all(&[format!(
                "--resume: there is no checkpoint {} in {} to resume from; running every member from the start",
                ckpt,
                a.out.display()
            )]);
        }
    }
    let Some((k, n)) = shard else {
        let keep = if a.resume { vec![ckpt] } else { vec![] };
        let inputs: Vec<std::path::PathBuf> = std::iter::once(ens.path.clone())
            .chain(ens.inputs.iter().map(|d| d.path.clone()))
            .collect();
        return Ok(Out::Whole(outdir::prepare(
            &a.out,
            outdir::HAZARD,
            force,
            &keep,
            &inputs,
        )?));
    };
    outdir::check_place(&a.out)?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("creating the output directory {}", a.out.display()))?;
    let lock = outdir::Lock::acquire(
        &a.out,
        &outdir::shard_lock_name(k, n),
        &format!("hazard --shard {k}/{n}"),
    )?;
    if !a.resume {
        for name in [run::part_name(k, n), ckpt] {
            let p = a.out.join(name);
            match std::fs::remove_file(&p) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(e).with_context(|| format!("removing {}", p.display())),
            }
        }
    }
    Ok(Out::Shard(lock))
}

/// Runs the members of `shard` (all without one) with a progress bar that counts failures.
fn run_members(
    ens: &Ensemble,
    a: &HazardArgs,
    shard: Option<(usize, usize)>,
    quiet: bool,
) -> Result<run::RunResult> {
    let pb = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    pb.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} members, {per_sec}, ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let failed = AtomicUsize::new(0);
    let req = run::Request {
        ens,
        out: &a.out,
        shard,
        resume: a.resume,
        stop_after: None,
    };
    let res = run::run(&req, &|n| pb.set_length(n as u64), &|row| {
        pb.inc(1);
        if !row.ok() {
            let f = failed.fetch_add(1, Ordering::Relaxed) + 1;
            pb.set_message(format!("({f} failed)"));
        }
    });
    pb.finish_and_clear();
    Ok(res?)
}

/// Shard `k` of `n`: its counts go into a partial file for `granava merge`.
fn write_shard(
    ens: &Ensemble,
    a: &HazardArgs,
    res: &run::RunResult,
    (k, n): (usize, usize),
) -> Result<()> {
    let acc = &res.accum;
    let (n_ok, n_failed) = (acc.n_ok(), acc.n_failed());
    let part = a.out.join(run::part_name(k, n));
    let bytes = accum::encode(run::header(ens, res.range.clone(), Some((k, n)), true), acc);
    io::write_bytes_atomic(&part, &bytes)?;
    remove_checkpoint(&res.checkpoint)?;
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "shard {k}/{n}: members {}..{} ({n_ok} ok, {n_failed} failed; {} run now in {:.1} s); partial file {}",
        res.range.start,
        res.range.end,
        res.ran,
        res.wall_s,
        part.display()
    );
    let _ = writeln!(
        so,
        "merge the shards with: granava merge {}/part-*-of-{n:04}.gvpart --out DIR",
        a.out.display()
    );
    Ok(())
}

/// The whole ensemble: the maps, members.csv and the report, then `manifest.json`.
fn write_whole(
    ens: &Ensemble,
    a: &HazardArgs,
    res: &run::RunResult,
    prep: &outdir::Prepared,
) -> Result<()> {
    let acc = &res.accum;
    let (n_ok, n_failed) = (acc.n_ok(), acc.n_failed());
    let info = maps::RunInfo {
        wall_s: Some(res.wall_s),
        ran: res.ran,
        resumed: res.resumed,
        threads: rayon::current_num_threads(),
        parts: 0,
        peak_rss_mib: maps::peak_rss_mib(),
    };
    if n_ok == 0 {
        maps::write_members_csv(&a.out.join("members.csv"), ens, acc)?;
        bail!(
            "no member succeeded ({n_failed} failed); see {} for their reasons",
            a.out.join("members.csv").display()
        );
    }
    let w = maps::write_outputs(ens, acc, &a.out, &info)?;
    // The manifest first, then the checkpoint goes: at every instant the folder holds one
    // or the other (a kill in between leaves both, and either rerun is right).
    run::abort_point("maps");
    prep.write_manifest(crate::VERSION_LINE)?;
    run::abort_point("manifest");
    remove_checkpoint(&res.checkpoint)?;
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "{}: {} members ({n_ok} ok, {n_failed} failed), {} run now in {:.1} s ({:.0} members/hour)",
        a.ensemble.display(),
        acc.rows.len(),
        res.ran,
        res.wall_s,
        res.ran as f64 / res.wall_s.max(1e-9) * 3600.0
    );
    print_written(&mut so, &a.out, &w);
    Ok(())
}

pub(super) fn cmd_merge(a: MergeArgs, force: bool) -> Result<()> {
    let (ens, acc) = merge::merge_parts(&a.parts)?;
    warn(&ens, acc.rows.len());
    // The parts may lie in the output folder: they are the input and stay.
    let out_abs = std::path::absolute(&a.out).unwrap_or(a.out.clone());
    let keep: Vec<String> = a
        .parts
        .iter()
        .filter(|p| {
            p.parent()
                .and_then(|d| std::path::absolute(d).ok())
                .is_some_and(|d| d == out_abs)
        })
        .filter_map(|p| p.file_name().and_then(|n| n.to_str()).map(str::to_string))
        .collect();
    let prep = outdir::prepare(&a.out, outdir::HAZARD, force, &keep, &a.parts)?;
    let info = maps::RunInfo {
        parts: a.parts.len(),
        threads: rayon::current_num_threads(),
        ..Default::default()
    };
    if acc.n_ok() == 0 {
        maps::write_members_csv(&a.out.join("members.csv"), &ens, &acc)?;
        bail!(
            "no member succeeded; see {}",
            a.out.join("members.csv").display()
        );
    }
    let w = maps::write_outputs(&ens, &acc, &a.out, &info)?;
    prep.write_manifest(crate::VERSION_LINE)?;
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "merged {} parts: {} members ({} ok, {} failed)",
        a.parts.len(),
        acc.rows.len(),
        acc.n_ok(),
        acc.n_failed()
    );
    print_written(&mut so, &a.out, &w);
    Ok(())
}

/// The ensemble's warnings on stderr (they are in report.md too); shown even with --quiet.
fn warn(ens: &Ensemble, members: usize) {
    let mut se = std::io::stderr().lock();
    for w in ens.warnings(members) {
        let _ = writeln!(se, "warning: {w}");
    }
}

fn print_written(so: &mut impl std::io::Write, out: &Path, w: &maps::Written) {
    let _ = writeln!(so, "results in {}", out.display());
    for p in &w.maps {
        let _ = writeln!(so, "  map: {}", p.display());
    }
    let _ = writeln!(so, "  report: {}", w.report.display());
}

/// A finished run's checkpoint is stale: its counts are in the part or the maps now.
fn remove_checkpoint(path: &Path) -> Result<()> {
    if path.exists() {
        std::fs::remove_file(path).with_context(|| format!("removing {}", path.display()))?;
    }
    Ok(())
}
