//! One replicate of a coverage study: θ drawn from the priors, the twin made at θ, the
//! calibration against it, and where θ falls in the posterior; its record
//! (`replicate.toml`) and, written last, its completed marker (`complete`).

use std::path::{Path, PathBuf};

use rand::RngCore;
use serde::{Deserialize, Serialize};

use super::{CoverageError, Study, stats};
use crate::calibrate::{self, Calibration};
use crate::site::{self, TwinRequest};
use granava_core::sampling::{item_rng, open_unit};
use granava_files::io::{self, IoError};

/// Random streams of a study's seed, one per purpose.
const STREAM_THETA: u64 = 1;
const STREAM_TWIN: u64 = 2;
const STREAM_BAYES: u64 = 3;
/// The record of a replicate, and the marker written after it.
pub const RECORD_FILE: &str = "replicate.toml";
pub const COMPLETE_FILE: &str = "complete";

/// How a replicate ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Ok,
    /// The twin could not be made (e.g. θ affects nothing) or the calibration failed.
    Failed,
}

/// One parameter of a replicate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamRecord {
    pub name: String,
    /// θ, the value the twin was made with.
    pub truth: f64,
    /// Thinned draws below θ (0..=n_draws).
    pub rank: usize,
    /// Draws the rank is taken over (L, fewer when the posterior kept fewer).
    pub n_draws: usize,
    /// Fraction of all kept posterior draws below θ.
    pub pit: f64,
    pub median: f64,
    pub q05: f64,
    pub q95: f64,
    pub ess_bulk: f64,
    pub rhat: f64,
    /// The posterior's 90 % width over the prior's: its sharpness (1: nothing learnt).
    pub width_ratio: f64,
}

/// The record of one replicate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Record {
    pub replicate: usize,
    pub fingerprint: u32,
    pub status: Status,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub error: String,
    /// θ, by parameter, also when the replicate failed.
    pub truth: Vec<f64>,
    pub wall_s: f64,
    #[serde(default)]
    pub param: Vec<ParamRecord>,
}

/// `DIR/replicates/NNNN`.
pub fn dir(out: &Path, r: usize) -> PathBuf {
    out.join("replicates").join(format!("{r:04}"))
}

/// θ of replicate `r`: one uniform per parameter from stream (seed, 1, r), through each
/// truncated prior's quantile function.
pub fn theta(study: &Study, r: usize) -> Vec<f64> {
    let mut rng = item_rng(study.file.seed, STREAM_THETA, r as u64);
    study
        .cal
        .params
        .iter()
        .map(|p| p.prior.quantile(open_unit(&mut rng)))
        .collect()
}

/// The record of replicate `r` when it is complete with this study's fingerprint.
pub fn completed(study: &Study, out: &Path, r: usize) -> Option<Record> {
    let d = dir(out, r);
    let mark = std::fs::read_to_string(d.join(COMPLETE_FILE)).ok()?;
    if mark.trim() != format!("{:08x}", study.fingerprint) {
        return None;
    }
    let text = std::fs::read_to_string(d.join(RECORD_FILE)).ok()?;
    let rec: Record = toml::from_str(&text).ok()?;
    (rec.fingerprint == study.fingerprint && rec.replicate == r).then_some(rec)
}

/// Runs replicate `r` into `DIR/replicates/NNNN/` and writes its record, then its marker.
/// Only a failure to write there is an error; a failed twin or calibration is recorded.
pub fn run(study: &Study, out: &Path, r: usize) -> Result<Record, CoverageError> {
    let t0 = std::time::Instant::now();
    let d = dir(out, r);
    let mark = d.join(COMPLETE_FILE);
    // The marker goes first, so that a replicate interrupted now is never taken as complete.
    match std::fs::remove_file(&mark) {
        Ok(()) => {}
        // Nothing to remove: the replicate never completed.
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => {
            return Err(IoError::Io {
                path: mark,
                action: "remove the old marker",
                source: e,
            }
            .into());
        }
    }
    let truth = theta(study, r);
    let (status, error, param) = match calibrate_twin(study, &d, r, &truth) {
        Ok(p) => (Status::Ok, String::new(), p),
        Err(e) => (Status::Failed, e, Vec::new()),
    };
    let rec = Record {
        replicate: r,
        fingerprint: study.fingerprint,
        status,
        error,
        truth,
        wall_s: t0.elapsed().as_secs_f64(),
        param,
    };
    let text = toml::to_string(&rec).map_err(|e| IoError::Io {
        path: d.join(RECORD_FILE),
        action: "write the record",
        source: std::io::Error::other(e),
    })?;
    std::fs::create_dir_all(&d).map_err(|e| IoError::Io {
        path: d.clone(),
        action: "create the replicate folder",
        source: e,
    })?;
    io::write_bytes_atomic(&d.join(RECORD_FILE), text.as_bytes())?;
    io::write_bytes_atomic(&mark, format!("{:08x}\n", study.fingerprint).as_bytes())?;
    Ok(rec)
}

/// The twin at θ, the calibration against it and θ's place in the posterior; the error as
/// text (it goes into the record).
fn calibrate_twin(
    study: &Study,
    d: &Path,
    r: usize,
    truth: &[f64],
) -> Result<Vec<ParamRecord>, String> {
    let seed = study.file.seed;
    let site_dir = d.join("site");
    let mut overrides = study.overrides.clone();
    for (p, v) in study.cal.params.iter().zip(truth) {
        overrides.push((p.name.clone(), toml::Value::Float(*v)));
    }
    let noise = study.scalar_noise(r);
    let req = TwinRequest {
        scene: &study.cal.site.scene_path,
        out: &site_dir,
        overrides: &overrides,
        seed: item_rng(seed, STREAM_TWIN, r as u64).next_u64(),
        outline_jitter_m: study.jitter_m,
        volume_error: Some(noise.volume),
        runout_error_m: Some(noise.runout_m),
        front_times_s: &study.file.twin.front_times_s,
        front_error_m: Some(noise.front_m),
        points: &study.points,
        speed_error_m_s: Some(study.file.twin.speed_error_m_s),
        arrival_error_s: Some(study.file.twin.arrival_error_s),
    };
    let twin = site::make_twin(&req, &mut ()).map_err(|e| format!("twin: {e}"))?;
    let mut cal = Calibration::load_with_site(&study.file.calibration, Some(&twin.site_path))
        .map_err(|e| format!("calibration: {e}"))?;
    // Each replicate's emulator design and chains from a seed of its own: replicates must be
    // independent for the ranks to be.
    if let Some(b) = cal.file.bayes.as_mut() {
        b.seed = item_rng(seed, STREAM_BAYES, r as u64).next_u64() >> 1;
    }
    let res = calibrate::run(
        &cal,
        &d.join("calib"),
        None,
        granava_core::VERSION_LINE,
        &|_, _| {},
    )
    .map_err(|e| format!("calibration: {e}"))?;
    let b = res
        .bayes
        .ok_or_else(|| "calibration: no posterior".to_string())?;
    let l = study.file.rank_draws;
    let keep = stats::thin_indices(b.draws.len(), l);
    let mut out = Vec::new();
    for (k, p) in cal.params.iter().enumerate() {
        let all: Vec<f64> = b.draws.iter().map(|dr| dr.1[k]).collect();
        let thinned: Vec<f64> = keep.iter().map(|&i| all[i]).collect();
        let s = b.summary.iter().find(|s| s.name == p.name);
        let get = |f: fn(&calibrate::bayes::ParamSummary) -> f64| s.map_or(f64::NAN, f);
        out.push(ParamRecord {
            name: p.name.clone(),
            truth: truth[k],
            rank: stats::rank(truth[k], &thinned),
            n_draws: thinned.len(),
            pit: stats::pit(truth[k], &all),
            median: get(|s| s.median),
            q05: get(|s| s.q05),
            q95: get(|s| s.q95),
            ess_bulk: get(|s| s.ess_bulk),
            rhat: get(|s| s.rhat),
            width_ratio: (get(|s| s.q95) - get(|s| s.q05))
                / (p.prior.quantile(0.95) - p.prior.quantile(0.05)),
        });
    }
    if out.iter().any(|p| p.n_draws == 0) {
        return Err("calibration: the posterior kept no draws".into());
    }
    Ok(out)
}
