//! Command-line interface: clap arguments turned into validated requests, and the writers of a
//! run's results. Errors are anyhow here only.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::config::{self, SceneFile};
use crate::io::{self, RasterFormat};
use crate::observe;
use crate::plot::{self, MapLayer, Overlay, Series};
use crate::scene::Scene;
use crate::solver::{self, Observer, Outcome, RunOptions, SeriesRow, StopReason};
use crate::terrain::Raster;

pub use crate::VERSION_LINE;

#[derive(Parser, Debug)]
#[command(
    name = "granava",
    version,
    about = "Granular dense-snow avalanche simulation, calibration and hazard maps"
)]
pub struct Cli {
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long, global = true)]
    pub threads: Option<usize>,
    /// No progress bar.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    #[command(subcommand)]
    pub cmd: Cmd,
}

#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Run one avalanche: peak rasters, time series, summary, maps.
    Run(RunArgs),
    /// Run the closed-form verification suite: verify.csv, speed_accuracy.png, verify.md.
    Verify(VerifyArgs),
    /// Run one scene at several cell sizes: runout, affected area and deposit against cost.
    Resolution(ResolutionArgs),
    /// Run a scene and write its result as a synthetic observation site (a "twin").
    Observe(ObserveArgs),
    /// Calibrate scene parameters against a site's observations (Nelder–Mead or particle swarm).
    Calibrate(CalibrateArgs),
    /// Run an ensemble over uncertain inputs: probability and percentile maps, members.csv.
    Hazard(HazardArgs),
    /// Merge the partial files of a sharded ensemble into its maps.
    Merge(MergeArgs),
}

#[derive(Args, Debug)]
pub struct HazardArgs {
    /// Ensemble file (TOML): scene, members, seed, design, [[input]], [[threshold]], ...
    pub ensemble: PathBuf,
    /// Output directory: maps, members.csv, report.md (or the shard's partial file).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Run only shard K of N (1-based): members floor((K-1)·M/N) .. floor(K·M/N); writes
    /// DIR/part-KKKK-of-NNNN.gvpart for `granava merge`.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Override the number of members (`members`).
    #[arg(long, value_name = "M")]
    pub members: Option<usize>,
    /// Carry on from the checkpoint in DIR (members already done are not run again).
    #[arg(long)]
    pub resume: bool,
}

#[derive(Args, Debug)]
pub struct MergeArgs {
    /// Partial files (.gvpart) written by `granava hazard --shard K/N`.
    #[arg(required = true)]
    pub parts: Vec<PathBuf>,
    /// Output directory for the maps.
    #[arg(long, short)]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// Calibration file (TOML): site, [[parameter]], [objective], [optimiser], [bayes], [likelihood].
    pub calib: PathBuf,
    /// Output directory: trace.csv, best.toml, report.md, objective.png, best_map.png.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Override the optimiser's evaluation budget (`optimiser.max_evaluations`).
    #[arg(long, value_name = "N")]
    pub max_evaluations: Option<usize>,
}

#[derive(Args, Debug)]
pub struct ObserveArgs {
    /// Scene file (TOML) to run.
    pub scene: PathBuf,
    /// Site folder to write: site.toml, affected.geojson, deposit.geojson, truth.toml.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Seed of every random draw (outline jitter, volume error).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Move each outline vertex by a random offset of up to this many metres.
    #[arg(long, default_value_t = 0.0, value_name = "M")]
    pub outline_jitter_m: f64,
    /// Relative error R of the deposit volume: σ = R × volume, value drawn from N(volume, σ).
    #[arg(long, value_name = "R")]
    pub volume_error: Option<f64>,
    /// Override a scene value by its dotted name, e.g. --set friction.mu=0.2 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(Args, Debug)]
pub struct ResolutionArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Cell sizes (m), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "20,10,5,2.5")]
    pub cells: Vec<f64>,
    /// Output directory (resolution.csv, resolution.png).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Override a scene value by its dotted name (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(Args, Debug)]
pub struct VerifyArgs {
    /// Two coarse resolutions per case only (a few seconds; what the tests run).
    #[arg(long)]
    pub quick: bool,
    /// Output directory (created; existing results in it are replaced).
    #[arg(long, short)]
    pub out: PathBuf,
}

#[derive(Args, Debug)]
pub struct RunArgs {
    /// Scene file (TOML).
    pub scene: PathBuf,
    /// Output directory (created; existing results in it are replaced).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Override a scene value by its dotted name, e.g. --set friction.mu=0.2 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Raster format of the outputs (overrides output.format).
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// Time each part of the solver's loop and write the breakdown into summary.json
    /// (`profile`, seconds); friction and statistics then run as passes of their own.
    #[arg(long)]
    pub profile: bool,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum FormatArg {
    Geotiff,
    Ascii,
}

pub fn main_with(cli: Cli) -> Result<()> {
    if let Some(n) = cli.threads {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("setting up the thread pool")?;
    }
    match cli.cmd {
        Cmd::Run(a) => cmd_run(a, cli.quiet),
        Cmd::Verify(a) => cmd_verify(a, cli.quiet),
        Cmd::Resolution(a) => cmd_resolution(a, cli.quiet),
        Cmd::Observe(a) => cmd_observe(a, cli.quiet),
        Cmd::Calibrate(a) => cmd_calibrate(a, cli.quiet),
        Cmd::Hazard(a) => cmd_hazard(a, cli.quiet),
        Cmd::Merge(a) => cmd_merge(a),
    }
}

/// Parses `K/N` (1 ≤ K ≤ N).
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let bad = || anyhow::anyhow!("--shard {s:?}: expected K/N with 1 ≤ K ≤ N, e.g. --shard 2/8");
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if k == 0 || n == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

fn cmd_hazard(a: HazardArgs, quiet: bool) -> Result<()> {
    use crate::hazard::{Ensemble, accum, maps, run};
    use std::sync::atomic::{AtomicUsize, Ordering};
    let shard = a.shard.as_deref().map(parse_shard).transpose()?;
    if let Some((calib, csv)) = crate::hazard::posterior_source(&a.ensemble)? {
        ensure_posterior(&calib, &csv, shard.is_some(), quiet)?;
    }
    let ens = Ensemble::load(&a.ensemble, a.members)?;
    if let Some((_, n)) = shard
        && n > ens.members()
    {
        bail!(
            "--shard K/{n}: more shards than the {} members",
            ens.members()
        );
    }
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
        ens: &ens,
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
    let res = res?;
    let mut so = std::io::stdout().lock();
    if res.stopped {
        bail!(
            "stopped after {} members ({} set); {} members done are in the checkpoint {}: rerun with --resume",
            res.ran,
            run::STOP_AFTER_ENV,
            res.accum.rows.len(),
            res.checkpoint.display()
        );
    }
    let acc = &res.accum;
    let (n_ok, n_failed) = (acc.n_ok(), acc.n_failed());
    if let Some((k, n)) = shard {
        let part = a.out.join(run::part_name(k, n));
        let bytes = accum::encode(run::header(&ens, res.range.clone(), shard, true), acc);
        io::write_bytes_atomic(&part, &bytes)?;
        remove_checkpoint(&res.checkpoint)?;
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
        return Ok(());
    }
    let info = maps::RunInfo {
        wall_s: Some(res.wall_s),
        ran: res.ran,
        resumed: res.resumed,
        threads: rayon::current_num_threads(),
        parts: 0,
        peak_rss_mib: maps::peak_rss_mib(),
    };
    if n_ok == 0 {
        maps::write_members_csv(&a.out.join("members.csv"), &ens, acc)?;
        bail!(
            "no member succeeded ({n_failed} failed); see {} for their reasons",
            a.out.join("members.csv").display()
        );
    }
    let w = maps::write_outputs(&ens, acc, &a.out, &info)?;
    remove_checkpoint(&res.checkpoint)?;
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

fn print_written(so: &mut impl std::io::Write, out: &Path, w: &crate::hazard::maps::Written) {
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

/// Makes sure the posterior `csv` is the one `calib` writes: reuses it when the resolved
/// calibration beside it matches `calib` as it resolves now, else runs the calibration into
/// the CSV's folder (not from a shard: parallel shards would race on that folder).
fn ensure_posterior(calib: &Path, csv: &Path, is_shard: bool, quiet: bool) -> Result<()> {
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

fn cmd_merge(a: MergeArgs) -> Result<()> {
    use crate::hazard::{maps, merge};
    let (ens, acc) = merge::merge_parts(&a.parts)?;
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

fn cmd_verify(a: VerifyArgs, quiet: bool) -> Result<()> {
    use crate::suite;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("creating the output directory {}", a.out.display()))?;
    let pb = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(suite::configs(a.quick).len() as u64)
    };
    pb.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let rows = suite::run_suite(a.quick, &mut |label| {
        pb.inc(1);
        pb.set_message(label.to_string());
    });
    pb.finish_and_clear();
    let rows = rows.context("running the verification suite")?;
    let res = suite::write_outputs(&rows, &a.out, a.quick)?;
    let mut so = std::io::stdout().lock();
    for r in &res {
        let _ = writeln!(so, "{}", r.line());
    }
    if a.quick {
        let _ = writeln!(
            so,
            "(quick suite: coarse resolutions only; run without --quick to check the targets)"
        );
    }
    let _ = writeln!(
        so,
        "{} runs; results in {} (verify.csv, speed_accuracy.png, verify.md)",
        rows.len(),
        a.out.display()
    );
    Ok(())
}

fn cmd_resolution(a: ResolutionArgs, quiet: bool) -> Result<()> {
    use crate::study;
    let overrides = a
        .set
        .iter()
        .map(|s| config::parse_override(s).map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("creating the output directory {}", a.out.display()))?;
    let pb = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(a.cells.len() as u64)
    };
    pb.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let rows = study::resolution_study(&a.scene, &overrides, &a.cells, &mut |c| {
        pb.set_message(format!("{c} m cells"));
        pb.inc(1);
    });
    pb.finish_and_clear();
    let rows = rows?;
    io::write_with_atomic(&a.out.join("resolution.csv"), |w| {
        let mut wr = csv::Writer::from_writer(w);
        for r in &rows {
            wr.serialize(r).map_err(std::io::Error::other)?;
        }
        wr.flush()
    })?;
    let series = study::relative_to_finest(&rows);
    let curves: Vec<plot::Curve> = series
        .iter()
        .map(|(l, x, y)| plot::Curve { label: l, x, y })
        .collect();
    let name = a
        .scene
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let cells: Vec<String> = rows.iter().map(|r| format!("{}", r.cell_m)).collect();
    plot::xy_png(
        &a.out.join("resolution.png"),
        &format!(
            "{name}: outcome against cost at {} m cells",
            cells.join(", ")
        ),
        "wall time of one run (s)",
        "difference from the finest run (%)",
        true,
        false,
        &curves,
    )?;
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "cell (m)  wall (s)  runout (m)  affected area (m²)  deposited (m³)"
    );
    for r in &rows {
        let _ = writeln!(
            so,
            "{:8}  {:8.2}  {:10}  {:18.0}  {:14.0}",
            r.cell_m,
            r.wall_time_s,
            r.runout_m.map_or("n/a".into(), |v| format!("{v:.0}")),
            r.affected_area_m2,
            r.deposited_volume_m3
        );
    }
    let _ = writeln!(
        so,
        "results in {} (resolution.csv, resolution.png)",
        a.out.display()
    );
    Ok(())
}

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

fn cmd_run(a: RunArgs, quiet: bool) -> Result<()> {
    let overrides = a
        .set
        .iter()
        .map(|s| config::parse_override(s).map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    let mut sf = config::read_scene_file(&a.scene, &overrides)?;
    if let Some(f) = a.format {
        sf.output.format = match f {
            FormatArg::Geotiff => RasterFormat::GeoTiff,
            FormatArg::Ascii => RasterFormat::Ascii,
        };
    }
    let scene = sf.resolve(&a.scene)?;
    // On a worker of the pool, so that the solver's parallel passes split their rows between
    // this thread and the others (from outside the pool each pass would be injected and this
    // thread would sleep until it completes).
    let summary = rayon::scope(|_| run_and_write(&sf, &scene, &a.out, a.profile, quiet))?;
    // Printing must not panic when the reader has gone (e.g. `| head`).
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "{}: {} in {:.1} s simulated ({} steps, {:.2} s wall); runout {}; max speed {:.1} m/s; mass balance error {:.1e}",
        a.scene.display(),
        summary.stop_reason_text(),
        summary.simulated_time_s,
        summary.steps,
        summary.wall_time_s,
        summary
            .runout_m
            .map_or("n/a (no thalweg)".to_string(), |r| format!("{r:.0} m")),
        summary.max_speed_m_s,
        summary.mass_balance_rel_error
    );
    let _ = writeln!(so, "results in {}", a.out.display());
    let _ = writeln!(so, "  map: {}", a.out.join("map.png").display());
    Ok(())
}

fn cmd_observe(a: ObserveArgs, quiet: bool) -> Result<()> {
    use crate::site;
    let overrides = a
        .set
        .iter()
        .map(|s| config::parse_override(s).map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    let req = site::TwinRequest {
        scene: &a.scene,
        out: &a.out,
        overrides: &overrides,
        seed: a.seed,
        outline_jitter_m: a.outline_jitter_m,
        volume_error: a.volume_error,
    };
    let mut prog = progress(quiet);
    let result = site::make_twin(&req, &mut prog);
    if let Some(pb) = &prog.0 {
        pb.finish_and_clear();
    }
    let r = result?;
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "{}: affected {} cells ({:.0} m²), deposit {} cells holding {:.4e} m³ (written as observed: {:.4e} m³); runout {}",
        a.scene.display(),
        r.affected_cells,
        r.affected_area_m2,
        r.deposit_cells,
        r.deposited_m3,
        r.observed_volume_m3,
        r.runout_m
            .map_or("n/a (no thalweg)".to_string(), |v| format!("{v:.0} m"))
    );
    let _ = writeln!(so, "site written: {}", r.site_path.display());
    Ok(())
}

fn cmd_calibrate(a: CalibrateArgs, quiet: bool) -> Result<()> {
    use crate::calibrate::{self, Calibration, Evaluation};
    let cal = Calibration::load(&a.calib)?;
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
    let res = calibrate::run(&cal, &a.out, a.max_evaluations, VERSION_LINE, &progress);
    pb.finish_and_clear();
    print_calibration(&a, &cal, &res?);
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
    for p in r.bayes.iter().flat_map(|b| &b.summary) {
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
    let _ = writeln!(
        so,
        "results in {} ({})",
        a.out.display(),
        r.files.join(", ")
    );
}

/// What `summary.json` holds.
#[derive(Serialize, Debug)]
pub struct Summary {
    pub granava_version: String,
    pub scene: String,
    pub steps: usize,
    pub simulated_time_s: f64,
    pub wall_time_s: f64,
    pub cell_updates_per_s: f64,
    pub max_speed_m_s: f64,
    pub max_depth_m: f64,
    pub final_volume_m3: f64,
    pub released_volume_m3: f64,
    pub inflow_volume_m3: f64,
    pub eroded_volume_m3: f64,
    pub deposited_volume_m3: f64,
    pub outflow_volume_m3: f64,
    pub mass_balance_rel_error: f64,
    /// Residual of the number-density budget (Eq. 25), relative; 0 without snowballs.
    pub number_balance_rel_error: f64,
    /// Largest snowball fraction c1, and when (s).
    pub max_c1: f64,
    pub max_c1_time_s: f64,
    pub stop_reason: StopReason,
    pub runout_m: Option<f64>,
    pub runout_angle_deg: Option<f64>,
    pub affected_area_m2: f64,
    pub pressure_threshold_kpa: f64,
    pub threads: usize,
    /// With `--profile`: seconds per part of the solver's loop.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub profile: Option<solver::Profile>,
}

impl Summary {
    fn stop_reason_text(&self) -> &'static str {
        match self.stop_reason {
            StopReason::KineticEnergy => "stopped (kinetic energy below threshold)",
            StopReason::Deposited => "stopped (everything at rest)",
            StopReason::TEnd => "reached t_end",
            StopReason::LeftDomain => "all material left the domain",
        }
    }
}

/// Runs a resolved scene and writes every result into `out`. `summary.json` is written last,
/// so its presence means the directory is complete.
pub fn run_and_write(
    sf: &SceneFile,
    scene: &Scene,
    out: &Path,
    profile: bool,
    quiet: bool,
) -> Result<Summary> {
    std::fs::create_dir_all(out)
        .with_context(|| format!("creating the output directory {}", out.display()))?;
    let summary_path = out.join("summary.json");
    if summary_path.exists() {
        std::fs::remove_file(&summary_path)
            .with_context(|| format!("removing the old {}", summary_path.display()))?;
    }
    let resolved = format!(
        "# {VERSION_LINE}\n# resolved scene: every default filled in; re-run with `granava run {} --out DIR`\n{}",
        out.join("scene.resolved.toml").display(),
        sf.to_toml()
    );
    io::write_bytes_atomic(&out.join("scene.resolved.toml"), resolved.as_bytes())?;

    let opts = RunOptions {
        snapshot_times_s: sf.output.snapshots.clone(),
        profile,
    };
    let mut prog = progress(quiet);
    let t0 = Instant::now();
    let result = solver::run(scene, &opts, &mut prog);
    let wall = t0.elapsed().as_secs_f64();
    if let Some(pb) = &prog.0 {
        pb.finish_and_clear();
    }
    let outcome = result
        .with_context(|| format!("simulating {}", sf.name.as_deref().unwrap_or("the scene")))?;

    let fmt = sf.output.format;
    let g = &scene.dem.geom;
    let raster = |v: &Vec<f64>| Raster {
        geom: g.clone(),
        data: v.clone(),
    };
    let ext = fmt.extension();
    let mut fields: Vec<(&str, &Vec<f64>)> = vec![
        ("peak_depth_m", &outcome.peak_depth),
        ("peak_speed_m_s", &outcome.peak_speed),
        ("peak_pressure_kpa", &outcome.peak_pressure_kpa),
        ("deposit_depth_m", &outcome.final_depth),
        ("arrival_time_s", &outcome.arrival_s),
    ];
    if scene.flocculates() {
        fields.push(("peak_c1", &outcome.peak_c1));
        fields.push(("final_c1", &outcome.final_c1));
    }
    if scene.erodes() {
        fields.push(("eroded_depth_m", &outcome.eroded_depth));
    }
    for (name, v) in fields {
        let mut r = raster(v);
        mask_outside(&mut r, &scene.dem);
        io::write_raster(&out.join(format!("{name}.{ext}")), &r, fmt)?;
    }
    for s in &outcome.snapshots {
        for (name, v) in [("depth_m", &s.depth), ("speed_m_s", &s.speed)] {
            let mut r = raster(v);
            mask_outside(&mut r, &scene.dem);
            io::write_raster(
                &out.join(format!("snapshot_t{:07.1}s_{name}.{ext}", s.t_s)),
                &r,
                fmt,
            )?;
        }
    }
    write_series(&out.join("timeseries.csv"), &outcome.series)?;

    let thr = sf.output.pressure_threshold_kpa;
    let mask = observe::affected_mask(&outcome, thr);
    let runout = observe::runout_m(scene, &mask);
    let summary = Summary {
        granava_version: VERSION_LINE.to_string(),
        scene: sf.name.clone().unwrap_or_default(),
        steps: outcome.steps,
        simulated_time_s: outcome.simulated_time_s,
        wall_time_s: wall,
        cell_updates_per_s: outcome.cell_updates as f64 / wall.max(1e-9),
        max_speed_m_s: outcome.max_speed_m_s,
        max_depth_m: outcome.max_depth_m,
        final_volume_m3: outcome.budget.flowing_m3 + outcome.budget.deposited_m3,
        released_volume_m3: outcome.budget.released_m3,
        inflow_volume_m3: outcome.budget.inflow_m3,
        eroded_volume_m3: outcome.budget.eroded_m3,
        deposited_volume_m3: outcome.budget.deposited_m3,
        outflow_volume_m3: outcome.budget.outflow_m3,
        mass_balance_rel_error: outcome.budget.rel_error(),
        number_balance_rel_error: outcome.number_budget.rel_error(),
        max_c1: outcome.max_c1,
        max_c1_time_s: outcome.max_c1_time_s,
        stop_reason: outcome.stop_reason,
        runout_m: runout,
        runout_angle_deg: runout.and_then(|r| observe::runout_angle_deg(scene, &mask, r)),
        affected_area_m2: observe::affected_area_m2(scene, &mask),
        pressure_threshold_kpa: thr,
        threads: rayon::current_num_threads(),
        profile: outcome.profile.clone(),
    };
    write_pictures(
        scene,
        &outcome,
        out,
        thr,
        sf.name.as_deref().unwrap_or("granava run"),
    )?;
    let json = serde_json::to_string_pretty(&summary).context("serialising the summary")?;
    io::write_bytes_atomic(&summary_path, json.as_bytes())?;
    Ok(summary)
}

fn mask_outside(r: &mut Raster<f64>, dem: &Raster<f64>) {
    for (v, z) in r.data.iter_mut().zip(&dem.data) {
        if !z.is_finite() {
            *v = f64::NAN;
        }
    }
}

fn write_series(path: &Path, rows: &[SeriesRow]) -> Result<()> {
    io::write_with_atomic(path, |w| {
        let mut wr = csv::Writer::from_writer(w);
        for r in rows {
            wr.serialize(r).map_err(std::io::Error::other)?;
        }
        wr.flush()
    })?;
    Ok(())
}

fn write_pictures(scene: &Scene, out: &Outcome, dir: &Path, thr: f64, title: &str) -> Result<()> {
    let g = &scene.dem.geom;
    let field = Raster {
        geom: g.clone(),
        data: out.peak_pressure_kpa.clone(),
    };
    let lines: Vec<_> = scene.thalweg.iter().cloned().collect();
    let inflow: Vec<_> = scene
        .inflow
        .iter()
        .map(|i| crate::terrain::Polyline {
            points: i.segment.to_vec(),
        })
        .collect();
    let overlays = [
        Overlay {
            polygons: &scene.release_outline,
            lines: &inflow,
            points: &[],
            color: (20, 20, 160),
            label: "release",
        },
        Overlay {
            polygons: &[],
            lines: &lines,
            points: &[],
            color: (40, 40, 40),
            label: "thalweg",
        },
    ];
    plot::map_png(
        &dir.join("map.png"),
        &format!("{title}: peak pressure"),
        &scene.dem,
        &MapLayer {
            field: &field,
            label: "peak pressure (kPa)",
            log_scale: true,
            min_visible: thr.min(0.1),
        },
        &overlays,
        &[thr],
    )?;
    if scene.flocculates() {
        let c1 = Raster {
            geom: g.clone(),
            data: out.peak_c1.clone(),
        };
        plot::map_png(
            &dir.join("map_c1.png"),
            &format!("{title}: peak snowball fraction c1"),
            &scene.dem,
            &MapLayer {
                field: &c1,
                label: "peak snowball fraction c1",
                log_scale: false,
                min_visible: 1e-4,
            },
            &overlays,
            &[],
        )?;
    }
    let t: Vec<f64> = out.series.iter().map(|r| r.t_s).collect();
    let col = |f: fn(&SeriesRow) -> f64| out.series.iter().map(f).collect::<Vec<f64>>();
    let speed = col(|r| r.max_speed_m_s);
    let depth = col(|r| r.max_depth_m);
    let flowing = col(|r| r.flowing_volume_m3);
    let front = col(|r| r.front_m);
    let mut panels = vec![
        Series {
            label: "max speed",
            unit: "m/s",
            values: &speed,
        },
        Series {
            label: "max depth",
            unit: "m",
            values: &depth,
        },
        Series {
            label: "moving volume",
            unit: "m³",
            values: &flowing,
        },
    ];
    let c1s = col(|r| r.max_c1);
    let c1m = col(|r| r.mean_c1);
    if scene.flocculates() {
        panels.push(Series {
            label: "max snowball fraction c1",
            unit: "-",
            values: &c1s,
        });
        panels.push(Series {
            label: "mean c1 of the moving snow",
            unit: "-",
            values: &c1m,
        });
    }
    if scene.thalweg.is_some() {
        panels.push(Series {
            label: "front along thalweg",
            unit: "m",
            values: &front,
        });
    }
    plot::timeseries_png(&dir.join("timeseries.png"), title, &t, &panels)?;
    Ok(())
}
