//! Command-line interface: clap arguments turned into validated requests (`args`), the
//! subcommands (`commands`, `hazard`, `evaluate`, `calibrate`), and the writers of a run's results
//! (`write`). Errors are anyhow here only.

use std::io::Write as _;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use crate::solver::{Observer, SeriesRow};

mod args;
mod calibrate;
mod commands;
mod coverage;
mod evaluate;
mod hazard;
mod write;

pub use crate::VERSION_LINE;
pub use args::{
    AffectedFieldArg, CalibrateArgs, Cli, Cmd, CoverageArgs, EvaluateArgs, FormatArg, HazardArgs,
    ImportAvaframeArgs, ImportCmd, MergeArgs, ObserveArgs, ResolutionArgs, RunArgs, VerifyArgs,
    parse_shard,
};
pub use write::{Summary, WriteOptions, run_and_write, run_and_write_outcome, simulate};

use calibrate::cmd_calibrate;
use commands::{cmd_observe, cmd_resolution, cmd_run, cmd_verify};
use coverage::cmd_coverage;
use hazard::{cmd_hazard, cmd_merge};

/// The most worker threads `--threads` may ask for, per core: more only adds contention,
/// and a huge count exhausts the system creating them.
pub const MAX_THREADS_PER_CORE: usize = 4;

/// Runs the subcommand `cli` names.
pub fn main_with(cli: Cli) -> Result<()> {
    // Before any work: a budget that cannot be read would otherwise refuse (or allow) requests
    // deep into a run.
    crate::io::budget::stated_budget_mib().map_err(anyhow::Error::msg)?;
    if let Some(n) = cli.threads {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        let max = MAX_THREADS_PER_CORE * cores;
        if n > max {
            bail!(
                "--threads {n}: at most {MAX_THREADS_PER_CORE} per core, {max} on this machine's {cores} cores; leave it out to use one per core"
            );
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("setting up the thread pool")?;
    }
    utf8_paths(&cli.cmd)?;
    let (q, f) = (cli.quiet, cli.force);
    match cli.cmd {
        Cmd::Run(a) => cmd_run(a, q, f),
        Cmd::Verify(a) => cmd_verify(a, q, f),
        Cmd::Resolution(a) => cmd_resolution(a, q, f),
        Cmd::Observe(a) => cmd_observe(a, q, f),
        Cmd::Calibrate(a) => cmd_calibrate(a, q, f),
        Cmd::Coverage(a) => cmd_coverage(a, q, f),
        Cmd::Hazard(a) => cmd_hazard(a, q, f),
        Cmd::Merge(a) => cmd_merge(a, f),
        Cmd::Evaluate(a) => evaluate::cmd_evaluate(a, f),
        Cmd::Import(ImportCmd::Avaframe(a)) => cmd_import_avaframe(a, f),
    }
}

/// The file and folder arguments of a command.
fn path_args(cmd: &Cmd) -> Vec<&std::path::Path> {
    let mut v: Vec<&std::path::Path> = Vec::new();
    match cmd {
        Cmd::Run(a) => v.extend([a.scene.as_path(), &a.out]),
        Cmd::Verify(a) => v.push(&a.out),
        Cmd::Resolution(a) => v.extend([a.scene.as_path(), &a.out]),
        Cmd::Observe(a) => {
            v.extend([a.scene.as_path(), &a.out]);
            v.extend(a.from_raster.as_deref());
        }
        Cmd::Calibrate(a) => v.extend([a.calib.as_path(), &a.out]),
        Cmd::Coverage(a) => v.extend([a.coverage.as_path(), &a.out]),
        Cmd::Hazard(a) => v.extend([a.ensemble.as_path(), &a.out]),
        Cmd::Merge(a) => {
            v.extend(a.parts.iter().map(|p| p.as_path()));
            v.push(&a.out);
        }
        Cmd::Evaluate(a) => v.extend([a.map.as_path(), &a.site, &a.out]),
        Cmd::Import(ImportCmd::Avaframe(a)) => v.extend([a.dir.as_path(), &a.out]),
    }
    v
}

/// Refuses, before any work, a path argument that is not valid UTF-8 (nor the current folder
/// where a path is relative to it; nor where a symlink leads). Paths are written into the
/// results' TOML and JSON (resolved scenes, manifests, part headers, input digests), which
/// hold UTF-8 only: such a path made a sharded run panic, left an empty
/// `scene.resolved.toml` and made an edited calibration look unchanged.
fn utf8_paths(cmd: &Cmd) -> Result<()> {
    let refuse = |p: &std::path::Path, what: &str| {
        anyhow::anyhow!(
            "{what} {} is not valid UTF-8 (shown with � for the bytes that are not): granava writes its paths into TOML and JSON results, which hold UTF-8 only; rename the file or folder (or move it to a path that is UTF-8) and run again",
            p.display()
        )
    };
    let args = path_args(cmd);
    for p in &args {
        if p.to_str().is_none() {
            return Err(refuse(p, "the path"));
        }
    }
    if args.iter().any(|p| p.is_relative()) {
        let cwd = std::env::current_dir().context("reading the current folder")?;
        if cwd.to_str().is_none() {
            return Err(refuse(
                &cwd,
                "the current folder, against which relative paths are taken,",
            ));
        }
    }
    for p in &args {
        // Where the path (or its folder, for an output not made yet) really is.
        let real = p
            .canonicalize()
            .or_else(|_| p.parent().map_or(Ok(p.to_path_buf()), |d| d.canonicalize()));
        if let Ok(r) = real
            && r.to_str().is_none()
        {
            return Err(refuse(&r, &format!("{} leads to the path", p.display())));
        }
    }
    Ok(())
}

/// `granava import avaframe`: one scene per release file; an existing file is kept unless `--force`.
fn cmd_import_avaframe(a: ImportAvaframeArgs, force: bool) -> Result<()> {
    let scenes = crate::import::import_avaframe(&a.dir, &a.out, force)?;
    let mut so = std::io::stdout().lock();
    for s in &scenes {
        let _ = writeln!(
            so,
            "scene written: {} (release {})",
            s.path.display(),
            s.release.display()
        );
    }
    let _ = writeln!(
        so,
        "run it: granava run {} --out DIR",
        scenes
            .first()
            .map_or(String::new(), |s| s.path.display().to_string())
    );
    Ok(())
}

/// The paths of a command's input files: `files` (the command's own file) and those `digests`
/// name; the output folder must not hold them under an output's name.
fn input_paths(
    files: &[&std::path::Path],
    digests: &[crate::config::InputDigest],
) -> Vec<std::path::PathBuf> {
    files
        .iter()
        .map(|p| p.to_path_buf())
        .chain(digests.iter().map(|d| d.path.clone()))
        .collect()
}

/// Warnings on stderr, shown even with --quiet.
fn warn_all(warnings: &[String]) {
    let mut se = std::io::stderr().lock();
    for w in warnings {
        let _ = writeln!(se, "warning: {w}");
    }
}

/// The progress bar of one simulation (none when quiet), fed by the solver's samples.
struct Progress(Option<ProgressBar>);

impl Observer for Progress {
    fn on_sample(&mut self, row: &SeriesRow, t_end_s: f64) {
        if let Some(pb) = &self.0 {
            pb.set_length((t_end_s * 10.0) as u64);
            pb.set_position((row.t_s * 10.0) as u64);
            pb.set_message(format!(
                "t = {:.0} s, max speed {:.1} m/s, moving {:.0} m³",
                row.t_s, row.max_speed_m_s, row.flowing_volume_m3
            ));
        }
    }
}

/// A [`Progress`] for one simulation, hidden when `quiet`.
fn progress(quiet: bool) -> Progress {
    if quiet {
        return Progress(None);
    }
    let pb = ProgressBar::new(1);
    pb.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    Progress(Some(pb))
}
