//! Running the members of an ensemble (or of one shard) in parallel, with checkpoints.
//!
//! Each member builds its scene from the base scene and its overrides, runs the solver and is
//! added to the accumulators under a lock (integer additions: the order does not matter). Every
//! `output.checkpoint_every` members the accumulators and the set of members done are written
//! atomically to `checkpoint.gvpart` (`checkpoint-KKKK-of-NNNN.gvpart` for a shard); `--resume`
//! reads it back and runs only the members not done. A member that fails (the scene rejects its
//! values, the solver diverges, or anything panics) is recorded with its reason and left out of
//! the counts.

use std::collections::BTreeMap;
use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::accum::{self, Accum, Layout, MemberRow, PartHeader};
use super::{Ensemble, HazardError};
use granava_core::measure;
use granava_core::scene::{Scene, StopRule};
use granava_core::solver::{self, Outcome, RunOptions, SolverError};
use granava_core::terrain::GridGeom;
use granava_files::config::ConfigError;

/// Environment variable that stops a run after this many members (a simulated kill, for tests:
/// the checkpoint is written and the command fails; `--resume` carries on).
pub const STOP_AFTER_ENV: &str = "GRANAVA_HAZARD_STOP_AFTER";

/// Environment variable naming a point at the end of a run where the process exits at once,
/// as a kill -9 there would stop it (for tests): `maps` (the maps written, no manifest yet)
/// or `manifest` (the manifest written, the checkpoint not yet removed).
pub const ABORT_AT_ENV: &str = "GRANAVA_ABORT_AT";

/// Exits at once, running no destructors (the lock stays, as after a kill), when
/// [`ABORT_AT_ENV`] names `point`.
pub fn abort_point(point: &str) {
    if std::env::var(ABORT_AT_ENV).is_ok_and(|p| p == point) {
        std::process::exit(137);
    }
}

/// The accumulator layout of an ensemble.
pub fn layout(ens: &Ensemble) -> Layout {
    Layout {
        grid: accum::GridHeader::of(&ens.base.scene.dem.geom),
        thresholds: ens.thresholds.clone(),
        hists: ens
            .percentiles
            .iter()
            .map(|(f, _)| (*f, f.bins()))
            .collect(),
    }
}

/// `part-KKKK-of-NNNN.gvpart`.
pub fn part_name(k: usize, n: usize) -> String {
    format!("part-{k:04}-of-{n:04}.gvpart")
}

/// The checkpoint's file name.
pub fn checkpoint_name(shard: Option<(usize, usize)>) -> String {
    match shard {
        None => "checkpoint.gvpart".into(),
        Some((k, n)) => format!("checkpoint-{k:04}-of-{n:04}.gvpart"),
    }
}

/// The header of a part written for `ens`.
pub fn header(
    ens: &Ensemble,
    range: std::ops::Range<usize>,
    shard: Option<(usize, usize)>,
    complete: bool,
) -> PartHeader {
    PartHeader {
        granava_version: granava_core::VERSION_LINE.to_string(),
        config_hash: format!("{:016x}", ens.hash),
        ensemble: ens.path.display().to_string(),
        members: ens.members(),
        range: [range.start, range.end],
        shard: shard.map(|(k, n)| [k, n]),
        complete,
        layout: layout(ens),
        tile: accum::TILE,
        n_ok: 0,
        n_failed: 0,
        param_names: ens.param_names.clone(),
        rows: Vec::new(),
        inputs: ens.inputs.clone(),
        canonical: Some(ens.canonical()),
    }
}

/// Members in the checkpoint this process wrote last (what an abrupt exit keeps).
pub static CHECKPOINTED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

fn same_grid(a: &GridGeom, b: &GridGeom) -> bool {
    a.same_grid(b)
}

/// Why a member failed; its message is the member's `reason` in `members.csv`.
#[derive(Debug, thiserror::Error)]
pub enum MemberError {
    /// The member's values make an invalid scene.
    #[error(transparent)]
    Scene(#[from] ConfigError),
    #[error("the member's values change the scene's grid")]
    GridChanged,
    #[error(transparent)]
    Solver(#[from] SolverError),
    /// The run ended at `numerics.max_steps`: its fields are of an unfinished avalanche.
    #[error(
        "stopped at numerics.max_steps = {0} before its stop rule (unfinished); raise numerics.max_steps or lower numerics.t_end_s"
    )]
    Unfinished(u64),
}

/// Builds member i's scene: the base scene with the member's values (`SceneBase::variant`:
/// the base's arrays are reused when only physics sections change).
fn member_scene(ens: &Ensemble, params: &[f64]) -> Result<(Scene, f64), MemberError> {
    let ov: Vec<(String, toml::Value)> = ens
        .param_names
        .iter()
        .zip(params)
        .map(|(n, v)| (n.clone(), toml::Value::Float(*v)))
        .collect();
    let (sf, sc) = ens.base.variant(&ov)?;
    if !same_grid(&sc.dem.geom, &ens.base.scene.dem.geom) {
        return Err(MemberError::GridChanged);
    }
    Ok((sc, sf.output.pressure_threshold_kpa))
}

/// Runs member i: its row, and its outcome when it succeeded.
pub fn run_member(ens: &Ensemble, i: usize) -> (MemberRow, Option<Outcome>) {
    let (params, posterior_row) = ens.member_params(i);
    let t0 = Instant::now();
    let result = std::panic::catch_unwind(AssertUnwindSafe(
        || -> Result<(Outcome, Option<f64>, StopRule), MemberError> {
            let (scene, thr) = member_scene(ens, &params)?;
            let opts = RunOptions {
                terrain: Some(ens.terrain.clone()),
                ..RunOptions::default()
            };
            let o = solver::run(&scene, &opts, &mut ())?;
            if o.stop_reason == solver::StopReason::MaxSteps {
                return Err(MemberError::Unfinished(scene.numerics.max_steps));
            }
            let mask = measure::affected_mask(&o, thr);
            let runout = measure::runout_m(&scene, &mask);
            Ok((o, runout, scene.numerics.stop))
        },
    ));
    let wall_s = t0.elapsed().as_secs_f64();
    let mut row = MemberRow {
        member: i,
        status: "ok".into(),
        reason: String::new(),
        params,
        posterior_row,
        runout_m: None,
        released_m3: None,
        final_volume_m3: None,
        deposited_m3: None,
        max_speed_m_s: None,
        max_depth_m: None,
        outflow_m3: None,
        outflow_fraction: None,
        wall_s,
    };
    let fail = |row: &mut MemberRow, why: String| {
        row.status = "failed".into();
        row.reason = why.replace(['\n', '\r'], " ");
    };
    match result {
        Ok(Ok((o, runout, rule))) => {
            if o.unfinished(rule) {
                row.reason = unfinished_reason(&o);
            }
            let b = &o.budget;
            row.runout_m = runout;
            row.released_m3 = Some(b.released_m3 + b.inflow_m3);
            row.final_volume_m3 = Some(b.flowing_m3 + b.deposited_m3);
            row.deposited_m3 = Some(b.deposited_m3);
            row.max_speed_m_s = Some(o.max_speed_m_s);
            row.max_depth_m = Some(o.max_depth_m);
            row.outflow_m3 = Some(b.outflow_m3);
            row.outflow_fraction = Some(b.outflow_fraction());
            (row, Some(o))
        }
        Ok(Err(e)) => {
            fail(&mut row, e.to_string());
            (row, None)
        }
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "unknown panic".into());
            fail(&mut row, format!("internal error (panic): {msg}"));
            (row, None)
        }
    }
}

/// The `reason` of a member that succeeded but ended unfinished (`Outcome::unfinished`): its
/// status stays "ok" (its maps count), `members.csv` and the report say it.
fn unfinished_reason(o: &Outcome) -> String {
    format!(
        "{UNFINISHED}: {:.1} % of the volume still moving at t = {:.0} s ({:?})",
        100.0 * o.moving_fraction(),
        o.simulated_time_s,
        o.stop_reason
    )
}

/// How the `reason` of an unfinished member starts.
pub const UNFINISHED: &str = "unfinished";

/// The warning about the members that ended with more than 1 % of their volume moving, if any.
pub fn unfinished_warning<'r>(rows: impl Iterator<Item = &'r MemberRow>) -> Option<String> {
    let (mut n, mut total, mut worst) = (0usize, 0usize, 0.0f64);
    let mut first = None;
    for r in rows
        .inspect(|_| total += 1)
        .filter(|r| r.ok() && r.reason.starts_with(UNFINISHED))
    {
        n += 1;
        first.get_or_insert(r.member);
        let pct = r
            .reason
            .split(": ")
            .nth(1)
            .and_then(|s| s.split(' ').next())
            .and_then(|s| s.parse::<f64>().ok())
            .unwrap_or(0.0);
        worst = worst.max(pct);
    }
    (n > 0).then(|| {
        format!(
            "UNFINISHED: {n} of {total} members ended on a limit (numerics.t_end_s or max_steps) or on the kinetic-energy rule with more than 1 % of their volume still moving (up to {worst:.1} %; the first is member {}, see the reason column of members.csv): their outlines and deposits are of avalanches still under way, so the maps may under-state the reach. Raise the limit, or with the kinetic-energy rule use numerics.stop = \"moving_volume\"",
            first.unwrap_or(0)
        )
    })
}

/// The warning about the members that lost more than 1 % of their volume off the terrain
/// (`solver::OUTFLOW_WARN_FRACTION`), if any: the maps stop at the terrain's edge.
pub fn outflow_warning<'r>(rows: impl Iterator<Item = &'r MemberRow>) -> Option<String> {
    let (mut n, mut total, mut worst, mut volume) = (0usize, 0usize, 0.0f64, 0.0f64);
    let mut first = None;
    for r in rows.inspect(|_| total += 1) {
        let f = r.outflow_fraction.unwrap_or(0.0);
        if r.ok() && f > granava_core::solver::OUTFLOW_WARN_FRACTION {
            n += 1;
            first.get_or_insert(r.member);
            worst = worst.max(f);
            volume = volume.max(r.outflow_m3.unwrap_or(0.0));
        }
    }
    (n > 0).then(|| {
        format!(
            "LEFT THE TERRAIN: {n} of {total} members lost more than 1 % of their volume across the DEM's edge or into NODATA (up to {:.1} %, {volume:.0} m³; the first is member {}, see members.csv's outflow_m3 and outflow_fraction): the probabilities stop where the terrain stops, so beyond its edge the map says nothing and near it the exceedance is under-stated. Extend the DEM downhill (or fill its NODATA)",
            100.0 * worst,
            first.unwrap_or(0)
        )
    })
}

/// The warnings about the members that ran: unfinished, and lost off the terrain.
pub fn member_warnings(rows: &BTreeMap<usize, MemberRow>) -> Vec<String> {
    [
        unfinished_warning(rows.values()),
        outflow_warning(rows.values()),
    ]
    .into_iter()
    .flatten()
    .collect()
}

/// What to run.
pub struct Request<'a> {
    pub ens: &'a Ensemble,
    pub out: &'a Path,
    /// (K, N), 1-based.
    pub shard: Option<(usize, usize)>,
    pub resume: bool,
    /// Stop after this many members (a simulated kill); None: from [`STOP_AFTER_ENV`].
    pub stop_after: Option<usize>,
}

/// What a run did.
pub struct RunResult {
    pub accum: Accum,
    pub range: std::ops::Range<usize>,
    /// Members done before this run (from the checkpoint).
    pub resumed: usize,
    /// Members run now.
    pub ran: usize,
    pub wall_s: f64,
    /// True when the run stopped early (the checkpoint holds what was done).
    pub stopped: bool,
    /// True when it stopped at an interruption (Ctrl-C, SIGTERM; see [`granava_files::io::interrupt`]).
    pub interrupted: bool,
    pub checkpoint: PathBuf,
    /// With `--resume`: true when there was no checkpoint (nor finished part) to resume
    /// from, so every member ran.
    pub nothing_to_resume: bool,
}

/// Runs the members of the request not done yet. `on_start(pending)` is called once,
/// `on_done(row)` after each member.
pub fn run(
    req: &Request,
    on_start: &dyn Fn(usize),
    on_done: &(dyn Fn(&MemberRow) + Sync),
) -> Result<RunResult, HazardError> {
    let ens = req.ens;
    let range = match req.shard {
        None => 0..ens.members(),
        Some((k, n)) => ens.shard_range(k, n),
    };
    std::fs::create_dir_all(req.out).map_err(|e| {
        HazardError::Other(format!(
            "creating the output directory {}: {e}",
            req.out.display()
        ))
    })?;
    let ckpt = Checkpoint {
        ens,
        range: range.clone(),
        shard: req.shard,
        path: req.out.join(checkpoint_name(req.shard)),
    };
    let (acc, found) = resumed_accum(req, &ckpt)?;
    let resumed = acc.rows.len();
    let pending: Vec<usize> = range
        .clone()
        .filter(|i| !acc.rows.contains_key(i))
        .collect();
    let stop_after = req.stop_after.or_else(|| {
        std::env::var(STOP_AFTER_ENV)
            .ok()
            .and_then(|s| s.trim().parse().ok())
    });
    on_start(pending.len());
    let t0 = Instant::now();
    let (acc, stopped) = run_pending(&ckpt, acc, &pending, stop_after, on_done)?;
    let wall_s = t0.elapsed().as_secs_f64();
    let interrupted = stopped && granava_files::io::interrupt::requested();
    if stopped {
        ckpt.write(&acc)?;
    }
    Ok(RunResult {
        ran: acc.rows.len() - resumed,
        accum: acc,
        range,
        resumed,
        wall_s,
        stopped,
        interrupted,
        checkpoint: ckpt.path,
        nothing_to_resume: req.resume && !found,
    })
}

/// Where and for what the checkpoint of a run is written.
struct Checkpoint<'a> {
    ens: &'a Ensemble,
    range: std::ops::Range<usize>,
    shard: Option<(usize, usize)>,
    path: PathBuf,
}

impl Checkpoint<'_> {
    /// Writes `acc` as an incomplete part, atomically (a kill leaves the previous checkpoint).
    fn write(&self, acc: &Accum) -> Result<(), HazardError> {
        let bytes = accum::encode(header(self.ens, self.range.clone(), self.shard, false), acc);
        granava_files::io::write_bytes_atomic(&self.path, &bytes)
            .map_err(|e| HazardError::Other(format!("writing the checkpoint: {e}")))?;
        CHECKPOINTED.store(acc.rows.len(), std::sync::atomic::Ordering::SeqCst);
        Ok(())
    }
}

/// The accumulators to start from: empty, or with `--resume` those of the checkpoint (or, for
/// a shard whose checkpoint is gone, of its finished part), which must be of this
/// configuration and of these members; and whether there was one.
fn resumed_accum(req: &Request, ckpt: &Checkpoint) -> Result<(Accum, bool), HazardError> {
    let acc = Accum::new(layout(req.ens));
    if !req.resume {
        return Ok((acc, false));
    }
    let from = if ckpt.path.is_file() {
        Some(ckpt.path.clone())
    } else {
        req.shard
            .map(|(k, n)| req.out.join(part_name(k, n)))
            .filter(|p| p.is_file())
    };
    let Some(p) = from else {
        return Ok((acc, false));
    };
    let part = accum::read_part(&p)?;
    let h = &part.header;
    CHECKPOINTED.store(part.accum.rows.len(), std::sync::atomic::Ordering::SeqCst);
    let want = format!("{:016x}", req.ens.hash);
    if h.config_hash != want {
        // Name the input file or the setting that differs.
        let why = granava_files::config::changed_input(&h.inputs, &req.ens.inputs)
            .or_else(|| {
                h.canonical.as_deref().and_then(|then| {
                    granava_files::io::file::changed_key(then, &req.ens.canonical())
                })
            })
            .map(|c| format!(": {c}"))
            .unwrap_or_default();
        return Err(HazardError::Other(format!(
            "{}: written for a different ensemble configuration (config hash {}, now {want}){why}; resume with the settings and files it was made with, or run without --resume and with --force to discard it and start again",
            p.display(),
            h.config_hash
        )));
    }
    let range = &ckpt.range;
    if h.range != [range.start, range.end] || part.accum.layout != acc.layout {
        return Err(HazardError::Other(format!(
            "{}: covers members {}..{}, this run {}..{}; resume with the same --shard",
            p.display(),
            h.range[0],
            h.range[1],
            range.start,
            range.end
        )));
    }
    Ok((part.accum, true))
}

/// Runs the `pending` members into `acc`, writing a checkpoint every `output.checkpoint_every`
/// members; with `stop_after`, starts only that many (a simulated kill). Returns the
/// accumulators and whether members were left unstarted, or the first checkpoint error.
fn run_pending(
    ckpt: &Checkpoint,
    acc: Accum,
    pending: &[usize],
    stop_after: Option<usize>,
    on_done: &(dyn Fn(&MemberRow) + Sync),
) -> Result<(Accum, bool), HazardError> {
    let ens = ckpt.ens;
    let every = ens.file.output.checkpoint_every;
    // Members are the parallel work, one per core (`solver::batch`: each on a private
    // one-thread pool, so the solver takes its sequential path); with fewer members than
    // threads a member runs here, with the pool's threads. The accumulators add each member
    // on this thread as it is done (integer counts: the order does not change them), so no
    // more than one member's grids per worker are held.
    let n = stop_after.map_or(pending.len(), |k| k.min(pending.len()));
    let done_before = acc.rows.len();
    let (mut acc, mut since, mut err) = (acc, 0usize, None::<HazardError>);
    let _ = granava_core::solver::batch::run_as_done(
        n,
        |k| {
            // Interrupted: the members under way finish, none starts (the caller writes the
            // checkpoint).
            if granava_files::io::interrupt::requested() {
                return None;
            }
            let (row, outcome) = run_member(ens, pending[k]);
            on_done(&row);
            Some((row, outcome))
        },
        |_, done| {
            let Some((row, outcome)) = done else {
                return Ok(());
            };
            acc.add(row, outcome.as_ref());
            drop(outcome);
            since += 1;
            if since >= every {
                since = 0;
                if let Err(e) = ckpt.write(&acc) {
                    err.get_or_insert(e);
                }
            }
            Ok::<(), std::convert::Infallible>(())
        },
    );
    match err {
        Some(e) => Err(e),
        None => {
            let stopped = n < pending.len() || acc.rows.len() < done_before + pending.len();
            Ok((acc, stopped))
        }
    }
}
