//! `granava hazard` and `granava merge`: ensembles of simulations over uncertain inputs,
//! streamed into per-cell integer accumulators, and the probabilistic hazard maps made from them.
//!
//! # The ensemble file
//!
//! ```toml
//! scene = "avakot.toml"            # the base scene, relative to this file
//! members = 1000                   # number of members (`--members M` overrides it)
//! seed = 2026                      # seed of every draw
//! design = "latin_hypercube"       # monte_carlo | latin_hypercube (default) | sobol (≤ 65536 members)
//! site = "../observations/avakot-twin/site.toml"  # optional: its observed outline is drawn
//!
//! [[input]]                        # any number; any numeric scene value by its dotted name
//! name = "friction.mu"
//! dist = { dist = "truncnormal", mean = 0.155, sd = 0.02, min = 0.1, max = 0.25 }
//!
//! [posterior]                      # optional: draws of a `granava calibrate` posterior
//! csv = "../results/calib/posterior.csv"
//! calibration = "calibrate-avakot-twin.toml"   # optional: what writes csv; run first when
//!                                  # csv is missing or was made by another calibration
//!
//! [[threshold]]                    # exceedance probability maps P(field > value)
//! field = "peak_pressure_kpa"
//! values = [1.0, 3.0, 30.0]
//!
//! [[percentile]]                   # percentile maps of a field (q in (0, 100))
//! field = "peak_depth_m"
//! values = [50, 90]
//!
//! [output]
//! format = "geotiff"               # or "ascii"
//! checkpoint_every = 50            # members between checkpoints (default 50)
//! precision = 0.02                 # target standard error of a probability (default 0.02)
//! ci_level = 0.95                  # level of the per-cell Wilson intervals (default 0.95)
//! ```
//!
//! Unknown keys are rejected everywhere. Distributions are those of [`granava_core::sampling::Dist`]
//! (uniform, normal, truncnormal, lognormal, triangular). Fields: `peak_pressure_kpa`,
//! `peak_depth_m`, `peak_speed_m_s`, `deposit_depth_m` (the names of `granava run`'s rasters);
//! "reached" is `peak_depth_m > 0.01`.
//!
//! A posterior CSV has a header `draw,chain,<dotted names...>,log_posterior`; every column but
//! `draw`, `chain` and `log_posterior` is a scene value. Member i takes row ⌊u_i · rows⌋ with
//! u_i the last coordinate of its design point (so Latin hypercube and Sobol designs stratify
//! over the rows too); a name may not be both an `[[input]]` and a posterior column. The
//! draws are grouped into chains by `chain` for their effective sample size, which bounds the
//! effective number of members ([`posterior`]).
//!
//! # Honest error bars
//!
//! Each probability raster comes with its Wilson score interval per cell (`ci_low_…`,
//! `ci_high_…`; [`granava_core::diagnostics::wilson`]), over the successful members, or, with a posterior, over
//! the effective number of members n·E/(n + E) (E the posterior's smallest ESS): conservative
//! where the map is driven by the inputs, right where it is driven by the parameters. The
//! report tests whether failed members differ from the others in an input (Mann–Whitney) and
//! warns when an `[[input]]` varies a value the posterior's calibration held fixed.
//!
//! # Reproducible, splittable, resumable
//!
//! Member i's inputs depend only on (design, seed, members, i) ([`granava_core::sampling::design_point`]),
//! and each member's result is added into integer counters (exceedance counts per threshold and
//! cell, histogram bin counts per cell), so the maps do not depend on the thread count, the order
//! in which members finish, or on how the members were split into shards. Shard K of N (1-based)
//! runs the members `floor((K-1)·M/N) .. floor(K·M/N)` (a contiguous block) and writes
//! `part-KKKK-of-NNNN.gvpart` ([`accum`] describes the format); `granava merge` adds the parts.

pub mod accum;
pub mod evaluate;
pub mod maps;
pub mod merge;
pub mod posterior;
pub mod report;
pub mod run;
pub mod stats;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::site::Site;
use granava_core::numfmt::shortest;
use granava_core::sampling::{
    Design, DesignError, Dist, SOBOL_MAX_DIMS, SOBOL_MAX_POINTS, check_sobol, design_point,
};
use granava_core::scene::Scene;
use granava_core::terrain::Polygon;
use granava_files::config::{self, ConfigError, InputDigest, SceneBase, abs};
use granava_files::io::{self, FileError, RasterFormat};

/// An ensemble error; the message names the file and says what to change.
#[derive(Debug, thiserror::Error)]
pub enum HazardError {
    /// The ensemble file, or a file it names, is unreadable or wrong.
    #[error(transparent)]
    File(#[from] FileError),
    /// A partial file (checkpoint or shard result) that cannot be read or is corrupt. The
    /// problem is part of the message and deliberately not a `source`, so that the CLI does
    /// not print it a second time as a cause.
    #[error("{}: {problem}", .path.display())]
    Part {
        path: PathBuf,
        problem: accum::PartError,
    },
    #[error("{0}")]
    Other(String),
}

/// The ensemble file as written.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnsembleFile {
    /// Base scene file (relative to the ensemble file).
    pub scene: PathBuf,
    pub members: usize,
    pub seed: u64,
    #[serde(default)]
    pub design: Design,
    /// Site file whose observed outline is drawn on the maps.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub site: Option<PathBuf>,
    #[serde(default, rename = "input", skip_serializing_if = "Vec::is_empty")]
    pub inputs: Vec<InputCfg>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub posterior: Option<PosteriorCfg>,
    #[serde(default, rename = "threshold", skip_serializing_if = "Vec::is_empty")]
    pub thresholds: Vec<ThresholdCfg>,
    #[serde(default, rename = "percentile", skip_serializing_if = "Vec::is_empty")]
    pub percentiles: Vec<PercentileCfg>,
    #[serde(default)]
    pub output: HazardOutputCfg,
}

/// One uncertain input: a numeric scene value by dotted name, and its distribution.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputCfg {
    pub name: String,
    pub dist: Dist,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PosteriorCfg {
    /// A `posterior.csv` written by `granava calibrate` (relative to the ensemble file).
    pub csv: PathBuf,
    /// The calibration file that writes it (relative to the ensemble file): `granava hazard`
    /// runs it into the folder of `csv` first when the posterior there is missing or was made
    /// by a different calibration (see [`posterior_source`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<PathBuf>,
}

/// Reads an ensemble file as written (no checks beyond its syntax and keys).
fn read_file(path: &Path) -> Result<EnsembleFile, HazardError> {
    io::read_toml(path, "ensemble file").map_err(HazardError::from)
}

/// The calibration behind an ensemble's posterior, if the file names one: (calibration file,
/// posterior CSV), both absolute. The caller runs the calibration into the CSV's folder when
/// the posterior there is missing or stale, before [`Ensemble::load`] reads it.
pub fn posterior_source(path: &Path) -> Result<Option<(PathBuf, PathBuf)>, HazardError> {
    let file = read_file(path)?;
    let path = std::path::absolute(path).unwrap_or(path.to_path_buf());
    let base = path.parent().unwrap_or(Path::new("."));
    Ok(file.posterior.and_then(|p| {
        let csv = abs(base, &p.csv);
        p.calibration.map(|c| (abs(base, &c), csv))
    }))
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThresholdCfg {
    pub field: String,
    pub values: Vec<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PercentileCfg {
    pub field: String,
    /// Percentiles in (0, 100).
    pub values: Vec<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HazardOutputCfg {
    pub format: RasterFormat,
    /// Members between two checkpoints.
    pub checkpoint_every: usize,
    /// Target standard error of a probability, for the "members needed" line of the report.
    pub precision: f64,
    /// Confidence level of the per-cell Wilson intervals (`ci_low_…`, `ci_high_…`), in (0, 1).
    pub ci_level: f64,
}

impl Default for HazardOutputCfg {
    fn default() -> Self {
        Self {
            format: RasterFormat::GeoTiff,
            checkpoint_every: 50,
            precision: 0.02,
            ci_level: 0.95,
        }
    }
}

/// A per-cell field of an outcome that maps can be made of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Field {
    PeakPressureKpa,
    PeakDepthM,
    PeakSpeedMS,
    DepositDepthM,
}

impl Field {
    pub const ALL: [Field; 4] = [
        Field::PeakPressureKpa,
        Field::PeakDepthM,
        Field::PeakSpeedMS,
        Field::DepositDepthM,
    ];

    /// The name used in files (as `granava run` names its rasters).
    pub fn name(self) -> &'static str {
        match self {
            Field::PeakPressureKpa => "peak_pressure_kpa",
            Field::PeakDepthM => "peak_depth_m",
            Field::PeakSpeedMS => "peak_speed_m_s",
            Field::DepositDepthM => "deposit_depth_m",
        }
    }

    /// Words and unit, for titles.
    pub fn label(self) -> (&'static str, &'static str) {
        match self {
            Field::PeakPressureKpa => ("peak pressure", "kPa"),
            Field::PeakDepthM => ("peak flow depth", "m"),
            Field::PeakSpeedMS => ("peak speed", "m/s"),
            Field::DepositDepthM => ("deposit depth", "m"),
        }
    }

    /// The field named `s` (its [`Field::name`]).
    pub fn parse(s: &str) -> Result<Field, UnknownField> {
        Field::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| UnknownField(s.to_string()))
    }

    /// Fixed histogram bins of the field (see [`accum::Bins`]): values from `floor` to
    /// `floor · 10^(bins/per_decade)`, 20 bins per decade (12 % wide).
    pub fn bins(self) -> accum::Bins {
        let (floor, decades) = match self {
            // 1 cm to 100 m.
            Field::PeakDepthM | Field::DepositDepthM => (0.01, 4),
            // 0.1 m/s to 1,000 m/s.
            Field::PeakSpeedMS => (0.1, 4),
            // 0.01 kPa to 10 MPa.
            Field::PeakPressureKpa => (0.01, 6),
        };
        accum::Bins {
            floor,
            per_decade: 20,
            bins: 20 * decades,
        }
    }

    /// The field's values in an outcome.
    pub fn values(self, o: &granava_core::solver::Outcome) -> &[f64] {
        match self {
            Field::PeakPressureKpa => &o.peak_pressure_kpa,
            Field::PeakDepthM => &o.peak_depth,
            Field::PeakSpeedMS => &o.peak_speed,
            Field::DepositDepthM => &o.final_depth,
        }
    }
}

/// A field name that is none of [`Field::ALL`]; the message lists the valid ones.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown field `{0}`; valid fields are: {valid} (for \"reached\" use peak_depth_m > 0.01)",
    valid = Field::ALL.map(Field::name).join(", ")
)]
pub struct UnknownField(pub String);

/// Draws of a calibration posterior.
#[derive(Clone, Debug)]
pub struct Posterior {
    pub path: PathBuf,
    pub names: Vec<String>,
    pub rows: Vec<Vec<f64>>,
    /// The `chain` of each row (all 0 without a `chain` column).
    pub chain: Vec<u64>,
    /// BLAKE3 of the file's bytes, hex.
    pub blake3: String,
}

/// A checked ensemble: the file with absolute paths, the base scene resolved, every name checked.
#[derive(Clone, Debug)]
pub struct Ensemble {
    pub path: PathBuf,
    pub file: EnsembleFile,
    /// The scene, read once; members are its variants.
    pub base: SceneBase,
    /// The base scene's slope metric, computed once for every member on its DEM.
    pub terrain: std::sync::Arc<granava_core::solver::Terrain>,
    pub site: Option<Site>,
    pub posterior: Option<Posterior>,
    /// The posterior's effective sample size per column.
    pub posterior_ess: Option<posterior::PosteriorEss>,
    /// What the posterior was conditioned on, and the inputs that contradict it.
    pub conditioning: Option<posterior::Conditioning>,
    /// The observations the posterior's calibration could not fit (its `ppc.csv`), one line
    /// each; `granava hazard` refuses such a posterior without `--accept-misfit`.
    pub misfit: Vec<String>,
    /// (field, threshold) pairs, in file order.
    pub thresholds: Vec<(Field, f64)>,
    /// Fields with percentile maps, and their percentiles.
    pub percentiles: Vec<(Field, Vec<f64>)>,
    /// Names of the members' parameters: the inputs, then the posterior columns.
    pub param_names: Vec<String>,
    /// Hash of everything that determines the members' counts (see [`Ensemble::canonical`]).
    pub hash: u64,
    /// The contents of every input file: the scene's, then the posterior.
    pub inputs: Vec<InputDigest>,
}

/// FNV-1a, 64 bits: a stable hash of bytes (identity of configurations, not security).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn check_name(path: &Path, what: &str, name: &str) -> Result<(), HazardError> {
    config::DottedKey::parse(name)
        .map_err(|e| FileError::invalid(path, format!("{what}: `name` = {e}")))?;
    Ok(())
}

/// Applies the `--members` override and checks the count (1 to 2³² − 1: member indices are
/// stored as u32).
fn set_members(
    path: &Path,
    file: &mut EnsembleFile,
    members: Option<usize>,
) -> Result<(), HazardError> {
    if let Some(m) = members {
        file.members = m;
    }
    if file.members == 0 {
        return Err(FileError::invalid(path, "`members` must be at least 1").into());
    }
    if file.members > u32::MAX as usize {
        return Err(FileError::invalid(path, "`members` must be below 2^32").into());
    }
    Ok(())
}

/// Makes the file's paths (scene, site, posterior) absolute, relative to the file `path`.
fn make_paths_absolute(path: &Path, file: &mut EnsembleFile) {
    let base = path.parent().unwrap_or(Path::new("."));
    file.scene = abs(base, &file.scene);
    if let Some(s) = &mut file.site {
        *s = abs(base, s);
    }
    if let Some(p) = &mut file.posterior {
        p.csv = abs(base, &p.csv);
        if let Some(c) = &mut p.calibration {
            *c = abs(base, c);
        }
    }
}

/// Checks `[output]`: a checkpoint interval ≥ 1 and a precision in (0, 0.5).
fn check_output(path: &Path, o: &HazardOutputCfg) -> Result<(), HazardError> {
    if o.checkpoint_every == 0 {
        return Err(
            FileError::invalid(path, "`output.checkpoint_every` must be at least 1").into(),
        );
    }
    if !(o.precision > 0.0 && o.precision < 0.5) {
        return Err(FileError::invalid(
            path,
            format!(
                "`output.precision` is a standard error of a probability, in (0, 0.5); got {}",
                o.precision
            ),
        )
        .into());
    }
    if !(o.ci_level > 0.0 && o.ci_level < 1.0) {
        return Err(FileError::invalid(
            path,
            format!(
                "`output.ci_level` is the confidence level of the map intervals, in (0, 1) (0.95 for 95 %); got {}",
                o.ci_level
            ),
        )
        .into());
    }
    Ok(())
}

/// (field, threshold) pairs and percentile fields, each field once.
type MapsAsked = (Vec<(Field, f64)>, Vec<(Field, Vec<f64>)>);

/// Checks that there is something to map, then `[[threshold]]` and `[[percentile]]`.
fn check_maps(path: &Path, file: &EnsembleFile) -> Result<MapsAsked, HazardError> {
    if file.thresholds.is_empty() && file.percentiles.is_empty() {
        return Err(FileError::invalid(
            path,
            "nothing to map: add a [[threshold]] (field, values) or a [[percentile]]",
        )
        .into());
    }
    Ok((
        check_thresholds(path, &file.thresholds)?,
        check_percentiles(path, &file.percentiles)?,
    ))
}

/// Known fields, finite values ≥ 0, no (field, value) twice; in file order.
/// The longest file name common file systems take (ext4, XFS, APFS, NTFS: 255 bytes).
const MAX_FILE_NAME_BYTES: usize = 255;

fn check_thresholds(path: &Path, cfg: &[ThresholdCfg]) -> Result<Vec<(Field, f64)>, HazardError> {
    let mut thresholds = Vec::new();
    for (k, t) in cfg.iter().enumerate() {
        let f = Field::parse(&t.field)
            .map_err(|m| FileError::invalid(path, format!("threshold[{k}]: {m}")))?;
        if t.values.is_empty() {
            return Err(
                FileError::invalid(path, format!("threshold[{k}]: `values` is empty")).into(),
            );
        }
        for &v in &t.values {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "threshold[{k}] ({}): {v} is not a finite value ≥ 0",
                        t.field
                    ),
                )
                .into());
            }
            // The map's file name holds the value: 1e-300 written out is longer than any file
            // system takes, found only when the maps are written after every member ran.
            let longest = format!("{}.tif.aux.xml", maps::prob_stem(f, v));
            if longest.len() > MAX_FILE_NAME_BYTES {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "threshold[{k}] ({}): {v} makes the map's file name {} bytes long (`{}…`), more than file systems take ({MAX_FILE_NAME_BYTES}); give a threshold with fewer digits",
                        t.field,
                        longest.len(),
                        longest.chars().take(40).collect::<String>()
                    ),
                )
                .into());
            }
            if thresholds.contains(&(f, v)) {
                return Err(FileError::invalid(
                    path,
                    format!("threshold {} > {v} is given twice", t.field),
                )
                .into());
            }
            thresholds.push((f, v));
        }
    }
    Ok(thresholds)
}

/// Known fields, percentiles in (0, 100); a field given twice gets the union of its values.
fn check_percentiles(
    path: &Path,
    cfg: &[PercentileCfg],
) -> Result<Vec<(Field, Vec<f64>)>, HazardError> {
    let mut percentiles: Vec<(Field, Vec<f64>)> = Vec::new();
    for (k, p) in cfg.iter().enumerate() {
        let f = Field::parse(&p.field)
            .map_err(|m| FileError::invalid(path, format!("percentile[{k}]: {m}")))?;
        if p.values.is_empty() {
            return Err(
                FileError::invalid(path, format!("percentile[{k}]: `values` is empty")).into(),
            );
        }
        if let Some(q) = p.values.iter().find(|q| !(**q > 0.0 && **q < 100.0)) {
            return Err(FileError::invalid(
                path,
                format!("percentile[{k}] ({}): {q} is not in (0, 100)", p.field),
            )
            .into());
        }
        if let Some((i, q)) = p
            .values
            .iter()
            .enumerate()
            .find(|(i, q)| p.values[..*i].contains(q))
        {
            return Err(FileError::invalid(
                path,
                format!(
                    "percentile[{k}] ({}): {q} is given twice in `values` (at {} and {i}, counting from 0); give each percentile once",
                    p.field,
                    p.values.iter().position(|x| x == q).unwrap_or(0)
                ),
            )
            .into());
        }
        match percentiles.iter_mut().find(|(g, _)| *g == f) {
            Some((_, qs)) => {
                for q in &p.values {
                    if !qs.contains(q) {
                        qs.push(*q);
                    }
                }
            }
            None => percentiles.push((f, p.values.clone())),
        }
    }
    Ok(percentiles)
}

/// Checks the inputs (valid distributions, each name once, names the scene takes without
/// changing its grid) and returns their names.
fn check_inputs(
    path: &Path,
    inputs: &[InputCfg],
    base: &SceneBase,
) -> Result<Vec<String>, HazardError> {
    let mut names: Vec<String> = Vec::new();
    for (k, inp) in inputs.iter().enumerate() {
        let what = format!("input[{k}] `{}`", inp.name);
        check_name(path, &what, &inp.name)?;
        inp.dist
            .validate()
            .map_err(|m| FileError::invalid(path, format!("{what}: distribution: {m}")))?;
        if names.contains(&inp.name) {
            return Err(FileError::invalid(path, format!("{what} is given twice")).into());
        }
        // The median alone may keep the grid (a cell size drawn around the scene's own) while
        // every other member changes it and fails at run time: the tails are tried too.
        // (At the tails only the grid is checked: a value the scene rejects there fails its
        // members one by one, as members.csv reports.)
        check_param(path, &what, base, &inp.name, inp.dist.quantile(0.5), false)?;
        for q in [0.01, 0.99] {
            let v = inp.dist.quantile(q);
            if v.is_finite() {
                check_param(path, &what, base, &inp.name, v, true)?;
            }
        }
        names.push(inp.name.clone());
    }
    Ok(names)
}

/// Reads the posterior CSV and checks its columns as scene values (at the first draw), none of
/// them an input; appends them to `names`.
fn load_posterior(
    path: &Path,
    csv: &Path,
    base: &SceneBase,
    names: &mut Vec<String>,
) -> Result<Posterior, HazardError> {
    let post = read_posterior(path, csv)?;
    for (c, n) in post.names.iter().enumerate() {
        let what = format!("posterior column `{n}`");
        check_name(path, &what, n)?;
        if names.contains(n) {
            return Err(FileError::invalid(
                path,
                format!(
                    "`{n}` is both an [[input]] and a column of the posterior {}; drop one",
                    post.path.display()
                ),
            )
            .into());
        }
        check_param(path, &what, base, n, post.rows[0][c], false)?;
        names.push(n.clone());
    }
    Ok(post)
}

/// Checks that the design can take the inputs (one more dimension for a posterior: its row)
/// and the members: a Sobol design is bounded by its generator ([`check_sobol`]).
fn check_design(path: &Path, file: &EnsembleFile, posterior: bool) -> Result<(), HazardError> {
    let dims = file.inputs.len() + posterior as usize;
    if file.design != Design::Sobol {
        return Ok(());
    }
    check_sobol(file.members, dims).map_err(|e| {
        let fix = match e {
            DesignError::SobolPoints { .. } => format!(
                "set `members` (or `--members`) to at most {SOBOL_MAX_POINTS}, or use `design = \"latin_hypercube\"` (or \"monte_carlo\"), which take any number"
            ),
            DesignError::SobolDims { .. } => format!(
                "use at most {SOBOL_MAX_DIMS} inputs (a posterior counts one), or another design"
            ),
        };
        FileError::invalid(path, format!("`design` = \"sobol\" with `members` = {}: {e}; {fix}", file.members)).into()
    })
}

/// Estimated bytes a member keeps until the end (its row: status, reason, values, results).
const MEMBER_ROW_BYTES: u64 = 256;

/// Refuses an ensemble whose member rows, accumulators and concurrent simulations exceed the
/// memory budget, before any of them is allocated.
fn check_memory(
    path: &Path,
    file: &EnsembleFile,
    base: &SceneBase,
    posterior: bool,
) -> Result<(), HazardError> {
    use granava_files::io::budget::{SOLVER_BYTES_PER_CELL, check, product};
    let g = &base.scene.dem.geom;
    let cells = g.len() as u64;
    let dims = (file.inputs.len() + posterior as usize) as u64;
    let rows = product(&[file.members as u64, MEMBER_ROW_BYTES + 8 * dims]);
    let thresholds: u64 = file.thresholds.iter().map(|t| t.values.len() as u64).sum();
    let bins: u64 = file
        .percentiles
        .iter()
        .filter_map(|p| Field::parse(&p.field).ok())
        .map(|f| f.bins().bins as u64)
        .sum();
    // Histograms fill only where the flow went, but may fill everywhere.
    let counters = product(&[cells, 4 * (thresholds + bins)]);
    let threads = rayon::current_num_threads() as u64;
    let sims = product(&[cells, SOLVER_BYTES_PER_CELL, threads]);
    let total = [rows, counters, sims]
        .into_iter()
        .try_fold(0u64, |a, b| b.and_then(|b| a.checked_add(b)));
    check(
        format!(
            "an ensemble of {} members on {} × {} cells ({threads} simulations at a time, {} maps)",
            file.members, g.ncols, g.nrows, thresholds + bins
        ),
        total,
        "lower `members` (or --members), run it in shards (--shard K/N), use fewer --threads, or coarsen the scene's grid",
    )
    .map_err(|e| FileError::invalid(path, e.to_string()).into())
}

/// Loads the site file `s`, whose scene must be on the ensemble scene's grid.
fn load_site(path: &Path, s: &Path, scene: &Scene) -> Result<Site, HazardError> {
    let site = Site::load(s)
        .map_err(|e| FileError::invalid(path, format!("`site` = {}: {e}", s.display())))?;
    if !site.geom.same_grid(&scene.dem.geom) {
        return Err(FileError::invalid(
            path,
            format!(
                "`site` = {}: its scene's grid differs from the ensemble's scene grid",
                s.display()
            ),
        )
        .into());
    }
    Ok(site)
}

impl Ensemble {
    /// Reads and checks an ensemble file; `members` overrides its `members`. The checks run in
    /// the file's order (members, output, scene, maps, inputs, posterior, design, site) and the
    /// first that fails is the error.
    pub fn load(path: &Path, members: Option<usize>) -> Result<Ensemble, HazardError> {
        let mut file = read_file(path)?;
        let path = std::path::absolute(path).unwrap_or(path.to_path_buf());
        let path = path.as_path();
        set_members(path, &mut file, members)?;
        make_paths_absolute(path, &mut file);
        check_output(path, &file.output)?;
        let base = SceneBase::load(&file.scene).map_err(|e| {
            FileError::invalid(path, format!("`scene` = {}: {e}", file.scene.display()))
        })?;
        let (thresholds, percentiles) = check_maps(path, &file)?;
        let mut names = check_inputs(path, &file.inputs, &base)?;
        let posterior = match &file.posterior {
            None => None,
            Some(p) => Some(load_posterior(path, &p.csv, &base, &mut names)?),
        };
        check_design(path, &file, posterior.is_some())?;
        let site = match &file.site {
            None => None,
            Some(s) => Some(load_site(path, s, &base.scene)?),
        };
        let conditioning = posterior::conditioning(path, &file)?;
        let misfit = match &file.posterior {
            Some(p) => posterior::misfit(&p.csv)?,
            None => Vec::new(),
        };
        check_memory(path, &file, &base, posterior.is_some())?;
        let mut inputs = base.inputs.clone();
        if let Some(p) = &posterior {
            inputs.push(InputDigest {
                key: "posterior.csv".into(),
                path: p.path.clone(),
                blake3: p.blake3.clone(),
            });
        }
        let mut ens = Ensemble {
            path: path.to_path_buf(),
            file,
            terrain: std::sync::Arc::new(granava_core::solver::Terrain::new(&base.scene.dem)),
            base,
            site,
            posterior_ess: posterior.as_ref().map(posterior::posterior_ess),
            conditioning,
            misfit,
            posterior,
            thresholds,
            percentiles,
            param_names: names,
            hash: 0,
            inputs,
        };
        ens.hash = fnv1a64(ens.canonical().as_bytes());
        Ok(ens)
    }

    /// Everything that determines the accumulated counts, as text: the granava version, the
    /// resolved base scene, the inputs, the posterior (path and content hash), members, seed,
    /// design, thresholds, percentile fields and their bins. Output settings, the site and the
    /// percentiles asked for (computed from the histograms) are not part of it.
    pub fn canonical(&self) -> String {
        let f = &self.file;
        let mut s = format!(
            "{}\nmembers = {}\nseed = {}\ndesign = {:?}\n",
            granava_core::VERSION_LINE,
            f.members,
            f.seed,
            f.design
        );
        for i in &f.inputs {
            s += &format!("input {} = {:?}\n", i.name, i.dist);
        }
        if let Some(p) = &self.posterior {
            s += &format!("posterior {} {}\n", p.path.display(), p.names.join(","));
        }
        // The contents of the DEM, polygons, lines and posterior: the same names with other
        // bytes are another ensemble.
        s += &config::digest_lines(&self.inputs);
        for (fl, v) in &self.thresholds {
            s += &format!("threshold {} > {v:?}\n", fl.name());
        }
        for (fl, _) in &self.percentiles {
            s += &format!("histogram {} {:?}\n", fl.name(), fl.bins());
        }
        s += "scene:\n";
        s += &self.base.file.to_toml();
        s
    }

    /// The resolved ensemble as TOML (`ensemble.resolved.toml`).
    pub fn resolved_toml(&self) -> String {
        let body = toml::to_string_pretty(&self.file)
            .unwrap_or_else(|e| format!("# could not serialise the ensemble: {e}\n"));
        format!(
            "# {}\n# resolved ensemble (paths absolute); config hash {:016x}\n{}{body}",
            granava_core::VERSION_LINE,
            self.hash,
            config::digest_lines(&self.inputs)
        )
    }

    /// Number of members.
    pub fn members(&self) -> usize {
        self.file.members
    }

    /// The smallest ESS of the posterior's columns (see [`posterior::PosteriorEss::min`]).
    pub fn posterior_ess_min(&self) -> Option<f64> {
        self.posterior_ess.as_ref().and_then(|e| e.min())
    }

    /// The number of trials of the Wilson intervals for `n_ok` successful members: `n_ok`,
    /// or with a posterior the effective number of members n·E/(n + E).
    pub fn interval_n(&self, n_ok: u64) -> f64 {
        match self.posterior_ess_min() {
            Some(e) => posterior::effective_members(n_ok as f64, e),
            None => n_ok as f64,
        }
    }

    /// Whether the lowest probability contour drawn ([`maps::PROB_CONTOURS`]) is resolved by
    /// `n_ok` successful members: a cell where no member exceeds must be told from one at the
    /// contour's level, i.e. the upper end of the Wilson interval at p̂ = 0, z²/(n + z²), must
    /// lie below it: n ≥ z²(1 − L)/L effective members. The sentence for the report and,
    /// when not resolved, the console.
    pub fn lowest_contour(&self, n_ok: u64) -> (bool, String) {
        let level = maps::PROB_CONTOURS[0];
        let z = granava_core::diagnostics::z_of_level(self.file.output.ci_level);
        let need_eff = z * z * (1.0 - level) / level;
        let n_w = self.interval_n(n_ok);
        let upper = granava_core::diagnostics::wilson(0.0, n_w, z).1;
        let resolved = n_w >= need_eff;
        let need = posterior::members_for_effective(need_eff, self.posterior_ess_min());
        let how = match need {
            Some(m) => format!(
                "{m:.0} successful members{}",
                if self.posterior.is_some() {
                    " (with the posterior's ESS)"
                } else {
                    ""
                }
            ),
            None => format!(
                "more posterior draws: the posterior is worth only about {:.0} independent draws, fewer than the {need_eff:.0} effective members it needs, so run the calibration's chains longer",
                self.posterior_ess_min().unwrap_or(0.0)
            ),
        };
        let text = if resolved {
            format!(
                "the lowest contour drawn, p = {}, is resolved: at p̂ = 0 the {} % interval's upper end is {:.4}, below it ({n_w:.0} effective members; {need_eff:.0} needed)",
                shortest(level),
                shortest(self.file.output.ci_level * 100.0),
                upper
            )
        } else {
            format!(
                "the lowest contour drawn, p = {}, is NOT resolved: a cell no member reached may still have p up to {:.4} (the {} % interval's upper end at p̂ = 0 over {n_w:.0} effective members), above the contour, so the p ≥ {} zone may be larger than drawn; it needs {need_eff:.0} effective members: {how}",
                shortest(level),
                upper,
                shortest(self.file.output.ci_level * 100.0),
                shortest(level),
            )
        };
        (resolved, text)
    }

    /// Warnings about the ensemble as configured, for stderr and the report: `[[input]]`s
    /// that the posterior's calibration held fixed, and more members than the posterior's ESS.
    /// The warning at the top of a map drawn from a posterior that cannot fit its
    /// observations (`misfit`); None where it fits.
    pub fn misfit_warning(&self) -> Option<String> {
        if self.misfit.is_empty() {
            return None;
        }
        let csv = self
            .file
            .posterior
            .as_ref()
            .map(|p| p.csv.display().to_string());
        Some(format!(
            "this map is drawn from a posterior whose calibration cannot fit its observations ({}; {} beside {}): its members carry that misfit, so its probabilities are not those of the observed behaviour. See the calibration's report.md",
            self.misfit.join("; "),
            posterior::PPC_FILE,
            csv.unwrap_or_default()
        ))
    }

    pub fn warnings(&self, members: usize) -> Vec<String> {
        let mut w = self
            .conditioning
            .as_ref()
            .map(|c| c.warnings())
            .unwrap_or_default();
        if let Some(e) = self.posterior_ess_min()
            && members as f64 > e
        {
            w.push(format!(
                "{members} members but the posterior's draws are worth about {e:.0} independent ones (smallest bulk/tail ESS): members beyond that add no information about the parameters; the effective number of members for the parameter-driven part is {:.0} (n·E/(n + E)). Run the calibration's chains longer, or use fewer members unless the [[input]]s need them",
                posterior::effective_members(members as f64, e)
            ));
        }
        // Before the run, as if every member succeeds; the report says it again with the
        // members that did.
        let (resolved, text) = self.lowest_contour(members as u64);
        if !resolved {
            w.push(format!("with {members} members {text}"));
        }
        w
    }

    /// Member i's parameter values (inputs, then posterior columns) and its posterior row:
    /// a function of (design, seed, members, i) only.
    pub fn member_params(&self, i: usize) -> (Vec<f64>, Option<usize>) {
        let f = &self.file;
        let dims = f.inputs.len() + self.posterior.is_some() as usize;
        let u = design_point(f.design, f.seed, f.members, i, dims);
        let mut v: Vec<f64> = f
            .inputs
            .iter()
            .zip(&u)
            .map(|(inp, u)| inp.dist.quantile(*u))
            .collect();
        let row = self.posterior.as_ref().map(|p| {
            let r = ((u[dims - 1] * p.rows.len() as f64).floor() as usize).min(p.rows.len() - 1);
            v.extend_from_slice(&p.rows[r]);
            r
        });
        (v, row)
    }

    /// The release outline and the observed outline (if a site gives one).
    pub fn outlines(&self) -> (&[Polygon], &[Polygon]) {
        (
            &self.base.scene.release_outline,
            self.site
                .as_ref()
                .and_then(|s| s.affected.as_deref())
                .unwrap_or(&[]),
        )
    }

    /// Members of shard k (1-based) of n: `floor((k-1)·M/n) .. floor(k·M/n)`.
    pub fn shard_range(&self, k: usize, n: usize) -> std::ops::Range<usize> {
        shard_range(self.members(), k, n)
    }
}

/// Members of shard k (1-based) of n out of m: `floor((k-1)·m/n) .. floor(k·m/n)`.
pub fn shard_range(m: usize, k: usize, n: usize) -> std::ops::Range<usize> {
    let at = |k: usize| ((k as u128 * m as u128) / n as u128) as usize;
    at(k - 1)..at(k)
}

/// Checks that the scene takes `name` as a number (at `value`) and that it keeps the grid.
fn check_param(
    path: &Path,
    what: &str,
    base: &SceneBase,
    name: &str,
    value: f64,
    grid_only: bool,
) -> Result<(), HazardError> {
    let ov = [(name.to_string(), toml::Value::Float(value))];
    let sf = base.variant_file(&ov).map_err(|e| {
        FileError::invalid(
            path,
            format!(
                "{what}: the scene does not accept this parameter (is the name right, and is it a number?): {e}"
            ),
        )
    })?;
    let sc = base.variant_scene(&sf, &ov);
    if grid_only && sc.is_err() {
        return Ok(());
    }
    let sc = sc.map_err(|e: ConfigError| {
        FileError::invalid(
            path,
            format!(
                "{what}: the scene rejects the value {value} (a quantile of its distribution): {e}"
            ),
        )
    })?;
    if !sc.dem.geom.same_grid(&base.scene.dem.geom) {
        return Err(FileError::invalid(
            path,
            format!("{what} changes the scene's grid (at {value}); terrain grids cannot vary in an ensemble: drop the input, or fix the value in the scene"),
        )
        .into());
    }
    Ok(())
}

/// Reads a posterior CSV (`draw,chain,<names...>,log_posterior`).
pub fn read_posterior(ens: &Path, csv_path: &Path) -> Result<Posterior, HazardError> {
    let bytes = std::fs::read(csv_path).map_err(|e| {
        FileError::invalid(
            ens,
            format!(
                "posterior: cannot read {}: {e}; `granava calibrate` with a Bayesian method writes it",
                csv_path.display()
            ),
        )
    })?;
    let bad = |m: String| -> HazardError {
        FileError::invalid(ens, format!("posterior {}: {m}", csv_path.display())).into()
    };
    let mut rd = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(bytes.as_slice());
    let header = rd
        .headers()
        .map_err(|e| bad(format!("bad header: {e}")))?
        .clone();
    let cols: Vec<(usize, String)> = header
        .iter()
        .enumerate()
        .filter(|(_, h)| !matches!(*h, "draw" | "chain" | "log_posterior"))
        .map(|(k, h)| (k, h.to_string()))
        .collect();
    if cols.is_empty() {
        return Err(bad(
            "no parameter column (expected draw,chain,<dotted names...>,log_posterior)".into(),
        ));
    }
    for (k, (c, n)) in cols.iter().enumerate() {
        if let Some((c0, _)) = cols[..k].iter().find(|(_, m)| m == n) {
            return Err(bad(format!(
                "column `{n}` appears twice in the header (columns {} and {}); a posterior has one column per parameter: remove the copy",
                c0 + 1,
                c + 1
            )));
        }
    }
    let chain_col = header.iter().position(|h| h == "chain");
    let mut rows = Vec::new();
    let mut chain = Vec::new();
    for (r, rec) in rd.records().enumerate() {
        let rec = rec.map_err(|e| bad(format!("row {}: {e}", r + 1)))?;
        if let Some(k) = chain_col {
            let s = rec.get(k).unwrap_or("");
            chain.push(s.parse::<u64>().map_err(|_| {
                bad(format!(
                    "row {} (line {}), column `chain`: {s:?} is not a chain number (0, 1, ...)",
                    r + 1,
                    r + 2
                ))
            })?);
        } else {
            chain.push(0);
        }
        let mut row = Vec::with_capacity(cols.len());
        for (k, name) in &cols {
            let s = rec.get(*k).unwrap_or("");
            let v: f64 = s.parse().map_err(|_| {
                bad(format!(
                    "row {} (line {}), column `{name}`: {s:?} is not a number",
                    r + 1,
                    r + 2
                ))
            })?;
            if !v.is_finite() {
                return Err(bad(format!(
                    "row {}, column `{name}`: {v} is not finite",
                    r + 1
                )));
            }
            row.push(v);
        }
        rows.push(row);
    }
    if rows.is_empty() {
        return Err(bad("no draws (the file has a header only)".into()));
    }
    Ok(Posterior {
        path: csv_path.to_path_buf(),
        names: cols.into_iter().map(|(_, n)| n).collect(),
        rows,
        chain,
        blake3: blake3::hash(&bytes).to_hex().to_string(),
    })
}
