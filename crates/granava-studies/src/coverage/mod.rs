//! `granava coverage`: simulation-based calibration (Talts et al. 2018, "Validating Bayesian
//! inference algorithms with simulation-based calibration") of a Bayesian calibration file.
//!
//! | file | what |
//! |---|---|
//! | `mod` | the coverage file ([`CoverageFile`]), [`Study::load`], [`run`]: replicates in parallel, resumed, then the outputs |
//! | `replicate` | one replicate: θ from the prior, its twin, its calibration, its record and completed marker |
//! | [`stats`] | ranks, posterior CDF at the truth, binomial bands, Wilson interval, χ² of a histogram |
//! | `report` | `coverage.csv`, `coverage.md`, `coverage.png`, `coverage.resolved.toml` |
//!
//! Replicate r draws θ from the calibration's priors (`sampling::item_rng(seed, 1, r)` through
//! each prior's quantile function), makes a synthetic twin of the calibration's scene at θ with
//! the study's noise (`site::make_twin`, into `DIR/replicates/NNNN/site/`), calibrates the
//! calibration file against that twin (`calibrate::run`, into `DIR/replicates/NNNN/calib/`) and
//! records where θ falls in its posterior. If the posterior is calibrated, θ is a draw from it:
//! its rank among L posterior draws is uniform on 0..=L and an interval of level α covers it
//! in a fraction α of the replicates.
//!
//! ```toml
//! calibration = "calibrate-coverage-quick.toml"  # relative to this file; needs [bayes]
//! replicates = 20          # --replicates overrides
//! seed = 1
//! rank_draws = 99          # L: posterior draws each rank is taken over (thinned evenly)
//! bins = 10                # most rank-histogram bins (fewer when replicates are few)
//!
//! noise = "likelihood"     # or "robustness": how the twins' scalar observations are drawn
//!
//! [twin]                   # the noise of each replicate's twin
//! outline_jitter_cells = 1.0   # or outline_jitter_m; at least one cell
//! volume_error = 0.1           # sd of ln(deposit volume) ("robustness"; "likelihood" when
//!                              # the calibration states no volume_sigma)
//! runout_error_m = 0.0         # sd of the runout point along the thalweg ("robustness")
//! front_times_s = [10.0]       # observe the front along the thalweg at these times
//! front_error_m = 0.0          # sd of each front position ("robustness")
//! points = [[185.0, 5.0]]      # observe the peak speed and arrival time here (both modes:
//! speed_error_m_s = 2.0        #   the twin's site states these σ, so they are the likelihood's)
//! arrival_error_s = 0.0        #   0: that quantity not observed
//! overrides = { "friction.xi" = 1500.0 }   # only when making the twin: mis-specification
//! ```
//!
//! **Noise.** Simulation-based calibration tests the inference only when the data are drawn
//! from the likelihood the calibration states. Under `noise = "likelihood"` (the default) each
//! twin's scalar observations are: the runout point and the front positions moved along the
//! thalweg by N(0, σ) with the calibration's `runout_sigma_m` and `front_sigma_m`, ln(volume) by N(0, σ) with its `volume_sigma` (or
//! `twin.volume_error` when it states none, which then is its σ), and, under `discrepancy =
//! "fixed"`, each σ widened to √(σ² + δ²) with δ ~ half-normal(τ) drawn per replicate. The
//! outline is not a scalar: it keeps `twin`'s jitter in both modes. `noise = "robustness"`:
//! the noise of `[twin]` whatever the calibration states: a test of the calibration against
//! twins that are not what it assumes, not of the inference.

mod replicate;
mod report;
pub mod stats;

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::calibrate::{CalibError, Calibration};
use granava_files::io::{self, FileError, IoError};
use granava_files::plot::PlotError;

pub use replicate::{ParamRecord, Record, Status};
pub use report::{COVERAGE_CSV, COVERAGE_MD, COVERAGE_PNG, RESOLVED_FILE};

/// An error of a coverage study; messages name the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum CoverageError {
    /// The coverage file is unreadable, not valid TOML, or holds a wrong value.
    #[error(transparent)]
    File(#[from] FileError),
    /// The calibration it names does not load.
    #[error("{path}: `calibration`: {source}")]
    Calibration {
        path: PathBuf,
        source: Box<CalibError>,
    },
    #[error(transparent)]
    Plot(#[from] PlotError),
}

impl From<IoError> for CoverageError {
    fn from(e: IoError) -> Self {
        CoverageError::File(e.into())
    }
}

/// A coverage file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoverageFile {
    /// The calibration file checked (relative to this file); its `site` is replaced by each
    /// replicate's twin, whose scene is the site's scene.
    pub calibration: PathBuf,
    #[serde(default = "default_replicates")]
    pub replicates: usize,
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// L: the posterior draws a rank is taken over.
    #[serde(default = "default_rank_draws")]
    pub rank_draws: usize,
    /// The most bins of a rank histogram.
    #[serde(default = "default_bins")]
    pub bins: usize,
    /// How the twins' scalar observations are drawn.
    #[serde(default)]
    pub noise: NoiseMode,
    #[serde(default)]
    pub twin: TwinCfg,
}

/// How each replicate's scalar observations are drawn (see the module's "Noise").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseMode {
    /// From the calibration's stated likelihood: a test of the inference.
    #[default]
    Likelihood,
    /// From `[twin]`: a test against realistic, possibly mis-stated, noise.
    Robustness,
}

/// `[twin]`: how each replicate's synthetic observations are made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TwinCfg {
    /// Largest random move of an outline vertex, in cells of the scene.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outline_jitter_cells: Option<f64>,
    /// The same in metres (give one of the two).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outline_jitter_m: Option<f64>,
    /// sd of ln(observed deposit volume) (0.1: about 10 %).
    pub volume_error: f64,
    /// sd (m) of the observed runout point along the thalweg (`noise = "robustness"`).
    pub runout_error_m: f64,
    /// Times (s) at which each twin observes the front position along the thalweg.
    pub front_times_s: Vec<f64>,
    /// sd (m) of each front position (`noise = "robustness"`).
    pub front_error_m: f64,
    /// Points [[x, y], …] at which each twin observes the peak speed and the arrival time
    /// (their σ below, written into the twin's site: the same in both modes).
    pub points: Vec<[f64; 2]>,
    /// sd (m/s) of each point's peak speed; 0: not observed.
    pub speed_error_m_s: f64,
    /// sd (s) of each point's arrival time; 0: not observed.
    pub arrival_error_s: f64,
    /// Scene values set only when making the twin, by dotted name (model mis-specification).
    pub overrides: toml::Table,
}

impl Default for TwinCfg {
    fn default() -> Self {
        Self {
            outline_jitter_cells: None,
            outline_jitter_m: None,
            volume_error: 0.1,
            runout_error_m: 0.0,
            front_times_s: Vec::new(),
            front_error_m: 0.0,
            points: Vec::new(),
            speed_error_m_s: 0.0,
            arrival_error_s: 0.0,
            overrides: toml::Table::new(),
        }
    }
}

fn default_replicates() -> usize {
    20
}
fn default_seed() -> u64 {
    1
}
fn default_rank_draws() -> usize {
    99
}
fn default_bins() -> usize {
    10
}

/// A checked coverage study.
pub struct Study {
    pub path: PathBuf,
    pub file: CoverageFile,
    /// The calibration as its file states it (its own site).
    pub cal: Calibration,
    /// The outline jitter (m).
    pub jitter_m: f64,
    /// The twin overrides, in key order.
    pub overrides: Vec<(String, toml::Value)>,
    /// `twin.points` as (x, y).
    pub points: Vec<(f64, f64)>,
    /// CRC-32 of everything a replicate's result depends on but its index: a replicate
    /// recorded with another fingerprint is redone.
    pub fingerprint: u32,
}

fn invalid(path: &Path, msg: impl Into<String>) -> CoverageError {
    FileError::invalid(path, msg).into()
}

impl Study {
    /// Reads and checks a coverage file and the calibration it names.
    pub fn load(path: &Path) -> Result<Study, CoverageError> {
        let mut file: CoverageFile = io::read_toml(path, "coverage file")?;
        let base = path.parent().unwrap_or(Path::new("."));
        let base = std::path::absolute(base).unwrap_or(base.to_path_buf());
        file.calibration = base.join(&file.calibration);
        let cal = Calibration::load(&file.calibration).map_err(|e| CoverageError::Calibration {
            path: path.to_path_buf(),
            source: Box::new(e),
        })?;
        check(path, &file, &cal)?;
        let cell_m = cal.base.scene.dem.geom.cell;
        let jitter_m = jitter_m(path, &file.twin, cell_m)?;
        let overrides = twin_overrides(path, &file, &cal)?;
        let fingerprint = fingerprint(&file, &cal)?;
        let points = file.twin.points.iter().map(|p| (p[0], p[1])).collect();
        Ok(Study {
            path: path.to_path_buf(),
            file,
            cal,
            jitter_m,
            overrides,
            points,
            fingerprint,
        })
    }

    /// Replicates to run: `replicates` unless overridden.
    pub fn replicates(&self, n: Option<usize>) -> usize {
        n.unwrap_or(self.file.replicates)
    }

    /// The sd of each replicate's scalar noise: the stated likelihood's σ (widened by the
    /// replicate's discrepancy draw under "fixed") or `[twin]`'s.
    pub fn scalar_noise(&self, r: usize) -> ScalarNoise {
        use crate::calibrate::file::Discrepancy;
        let (t, lk) = (&self.file.twin, &self.cal.file.likelihood);
        match self.file.noise {
            NoiseMode::Robustness => ScalarNoise {
                volume: t.volume_error,
                runout_m: t.runout_error_m,
                front_m: t.front_error_m,
            },
            NoiseMode::Likelihood => {
                let vol = lk.volume_sigma.unwrap_or(t.volume_error);
                let (run, front) = (lk.runout_sigma_m, lk.front_sigma_m);
                if lk.discrepancy != Discrepancy::Fixed {
                    return ScalarNoise {
                        volume: vol,
                        runout_m: run,
                        front_m: front,
                    };
                }
                // δ ~ half-normal(τ): |N(0, τ)|, one per term, from the replicate's stream.
                let mut rng =
                    granava_core::sampling::item_rng(self.file.seed, STREAM_DISCREPANCY, r as u64);
                let mut widen = |s: f64, tau: f64| {
                    let z: f64 =
                        rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng);
                    (s * s + (tau * z).powi(2)).sqrt()
                };
                ScalarNoise {
                    volume: widen(vol, lk.volume_discrepancy),
                    runout_m: widen(run, lk.runout_discrepancy_m),
                    front_m: widen(front, lk.front_discrepancy_m),
                }
            }
        }
    }
}

/// The settings that need only the file and the calibration.
fn check(path: &Path, f: &CoverageFile, cal: &Calibration) -> Result<(), CoverageError> {
    if cal.file.bayes.is_none() {
        return Err(invalid(
            path,
            format!(
                "`calibration`: {} has no [bayes] section, so it makes no posterior to check; add one",
                f.calibration.display()
            ),
        ));
    }
    if f.replicates == 0 {
        return Err(invalid(path, "`replicates` must be at least 1"));
    }
    if f.rank_draws < 2 {
        return Err(invalid(
            path,
            format!("`rank_draws` must be at least 2, got {}", f.rank_draws),
        ));
    }
    if f.bins < 2 || !(f.rank_draws + 1).is_multiple_of(f.bins) {
        return Err(invalid(
            path,
            format!(
                "`bins` = {} must be at least 2 and divide rank_draws + 1 = {} (so that every bin holds as many possible ranks)",
                f.bins,
                f.rank_draws + 1
            ),
        ));
    }
    let r = f.twin.volume_error;
    if !(r.is_finite() && r >= 0.0) {
        return Err(invalid(
            path,
            format!("`twin.volume_error` must be a relative error ≥ 0 (e.g. 0.1), got {r}"),
        ));
    }
    for (key, r) in [
        ("runout_error_m", f.twin.runout_error_m),
        ("front_error_m", f.twin.front_error_m),
        ("speed_error_m_s", f.twin.speed_error_m_s),
        ("arrival_error_s", f.twin.arrival_error_s),
    ] {
        if !(r.is_finite() && r >= 0.0) {
            return Err(invalid(
                path,
                format!("`twin.{key}` must be a finite sd ≥ 0, got {r}"),
            ));
        }
    }
    if !f.twin.points.is_empty() && f.twin.speed_error_m_s == 0.0 && f.twin.arrival_error_s == 0.0 {
        return Err(invalid(
            path,
            "`twin.points` observes the peak speed with `twin.speed_error_m_s` and the arrival time with `twin.arrival_error_s`; give at least one sd > 0",
        ));
    }
    if let Some(t) = f
        .twin
        .front_times_s
        .iter()
        .find(|t| !(t.is_finite() && **t >= 0.0))
    {
        return Err(invalid(
            path,
            format!("`twin.front_times_s`: {t} is not a time ≥ 0 s since release"),
        ));
    }
    Ok(())
}

/// The sd of a replicate's scalar observations' noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScalarNoise {
    /// Of ln(deposit volume).
    pub volume: f64,
    /// Of the runout along the thalweg (m).
    pub runout_m: f64,
    /// Of each front position (m).
    pub front_m: f64,
}

/// Random stream of the replicates' discrepancy draws (`noise = "likelihood"`, "fixed").
const STREAM_DISCREPANCY: u64 = 4;

/// The outline jitter in metres: one of `outline_jitter_cells` (default 1) and
/// `outline_jitter_m`, at least one cell (a traced outline is exact to the cell: less would
/// claim observations better than any real one).
fn jitter_m(path: &Path, t: &TwinCfg, cell_m: f64) -> Result<f64, CoverageError> {
    let (m, key) = match (t.outline_jitter_cells, t.outline_jitter_m) {
        (Some(_), Some(_)) => {
            return Err(invalid(
                path,
                "give one of `twin.outline_jitter_cells` and `twin.outline_jitter_m`, not both",
            ));
        }
        (Some(c), None) => (c * cell_m, "twin.outline_jitter_cells"),
        (None, Some(m)) => (m, "twin.outline_jitter_m"),
        (None, None) => (cell_m, "twin.outline_jitter_cells"),
    };
    if !(m.is_finite() && m >= cell_m * (1.0 - 1e-9)) {
        return Err(invalid(
            path,
            format!(
                "`{key}`: the outline jitter must be at least one cell ({cell_m} m), got {m} m"
            ),
        ));
    }
    Ok(m)
}

/// `twin.overrides` as (key, value), none naming a calibrated parameter (the replicate sets
/// those to θ).
fn twin_overrides(
    path: &Path,
    f: &CoverageFile,
    cal: &Calibration,
) -> Result<Vec<(String, toml::Value)>, CoverageError> {
    let mut out = Vec::new();
    for (k, v) in &f.twin.overrides {
        if cal.params.iter().any(|p| p.name == *k) {
            return Err(invalid(
                path,
                format!(
                    "`twin.overrides`: `{k}` is a calibrated parameter; each replicate draws it from the prior, so remove it here"
                ),
            ));
        }
        out.push((k.clone(), v.clone()));
    }
    // The overrides must make a scene: try them once now rather than in every replicate.
    let scene = &cal.site.scene_path;
    granava_files::config::load_scene(scene, &out).map_err(|e| {
        invalid(
            path,
            format!("`twin.overrides` on {}: {e}", scene.display()),
        )
    })?;
    Ok(out)
}

/// CRC-32 of the resolved coverage file (without `replicates`), the calibration file's text,
/// the scene file's text and the version.
fn fingerprint(f: &CoverageFile, cal: &Calibration) -> Result<u32, CoverageError> {
    let mut g = f.clone();
    g.replicates = 0;
    let mut h = crc32fast::Hasher::new();
    h.update(toml::to_string(&g).unwrap_or_default().as_bytes());
    for p in [&f.calibration, &cal.site.scene_path] {
        let text = std::fs::read(p).map_err(|e| IoError::Io {
            path: p.clone(),
            action: "read",
            source: e,
        })?;
        h.update(&text);
    }
    h.update(granava_core::VERSION_LINE.as_bytes());
    Ok(h.finalize())
}

/// What [`run`] did.
pub struct CoverageResult {
    /// Every replicate, in index order.
    pub records: Vec<Record>,
    /// Replicates run now, and those taken from an earlier run.
    pub ran: usize,
    pub resumed: usize,
    pub wall_s: f64,
    pub threads: usize,
    /// The files written in the output folder.
    pub files: Vec<&'static str>,
}

/// Runs the study into `out` (`replicates` replacing the file's count): replicates already
/// complete there with this study's fingerprint are read back, the others run in parallel
/// (each calibration parallel inside); `progress` is called after each replicate. Then the
/// outputs. A replicate whose twin or calibration fails is recorded as failed.
pub fn run(
    study: &Study,
    out: &Path,
    replicates: Option<usize>,
    progress: &(dyn Fn(&Record) + Sync),
) -> Result<CoverageResult, CoverageError> {
    let t0 = std::time::Instant::now();
    let n = study.replicates(replicates);
    if n == 0 {
        return Err(invalid(&study.path, "--replicates must be at least 1"));
    }
    std::fs::create_dir_all(out).map_err(|e| IoError::Io {
        path: out.to_path_buf(),
        action: "create the output directory",
        source: e,
    })?;
    let done: Vec<Option<Record>> = (0..n)
        .map(|r| replicate::completed(study, out, r))
        .collect();
    let resumed = done.iter().filter(|d| d.is_some()).count();
    let records: Vec<Record> = done
        .into_par_iter()
        .enumerate()
        .map(|(r, d)| match d {
            Some(rec) => Ok(rec),
            None => {
                let rec = replicate::run(study, out, r)?;
                progress(&rec);
                Ok(rec)
            }
        })
        .collect::<Result<_, CoverageError>>()?;
    let mut res = CoverageResult {
        ran: n - resumed,
        resumed,
        records,
        wall_s: t0.elapsed().as_secs_f64(),
        threads: rayon::current_num_threads(),
        files: Vec::new(),
    };
    res.files = report::write(study, out, &res)?;
    Ok(res)
}
