//! The command line: clap's structures, one per subcommand, and parsers of argument values.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(
    name = "granava",
    version,
    about = "Granular dense-snow avalanche simulation, calibration and hazard maps"
)]
pub struct Cli {
    /// Worker threads (default: all cores; at most 4 per core). Results do not depend on it.
    #[arg(long, global = true)]
    pub threads: Option<usize>,
    /// No progress bar.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// Replace files in --out that granava cannot tell are its own: another command's
    /// results, or files with the names this command writes but no earlier result of it.
    /// Without it such a folder is refused; files with other names are never touched.
    #[arg(long, global = true)]
    pub force: bool,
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
    /// Check a Bayesian calibration by simulation-based calibration: coverage.csv, coverage.md, coverage.png.
    Coverage(CoverageArgs),
    /// Run an ensemble over uncertain inputs: probability and percentile maps, members.csv.
    Hazard(HazardArgs),
    /// Merge the partial files of a sharded ensemble into its maps.
    Merge(MergeArgs),
    /// Score a probability map against a site's observed outline: ROC curve and AUROC with
    /// the members' Monte Carlo error (roc.csv, roc.png, evaluate.json).
    Evaluate(EvaluateArgs),
    /// Write granava scenes from another tool's input folder.
    #[command(subcommand)]
    Import(ImportCmd),
}

/// What `granava import` reads.
#[derive(Subcommand, Debug)]
pub enum ImportCmd {
    /// An AvaFrame avalanche directory (AVADIR/Inputs: DEM, REL/, ENT/, RES/, DAM/, LINES/):
    /// one scene per release file.
    Avaframe(ImportAvaframeArgs),
}

#[derive(Args, Debug)]
pub struct ImportAvaframeArgs {
    /// The avalanche directory (the folder holding Inputs/).
    pub dir: PathBuf,
    /// Scene file to write; with several release files, OUT_<release>.toml beside it, one each.
    #[arg(long, short)]
    pub out: PathBuf,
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
    /// Draw the map even though the posterior's calibration found a misfit (an observation
    /// outside its predictive check, ppc.csv); the map's report then says so at its top.
    #[arg(long)]
    pub accept_misfit: bool,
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
pub struct EvaluateArgs {
    /// A probability raster of `granava hazard` (prob_<field>_gt_<v>.tif or .asc).
    pub map: PathBuf,
    /// A site file (site.toml) with an observed affected outline (`affected`).
    pub site: PathBuf,
    /// Output directory: roc.csv, roc.png, evaluate.json.
    #[arg(long, short)]
    pub out: PathBuf,
    /// The successful members the map was counted over (default: the rows of members.csv
    /// beside the map with status `ok`).
    #[arg(long, value_name = "N")]
    pub members: Option<u64>,
    /// Bootstrap replicates of the members' Monte Carlo error (the interval's precision).
    #[arg(long, value_name = "B", default_value_t = crate::hazard::evaluate::DEFAULT_REPLICATES)]
    pub replicates: usize,
    /// Seed of the bootstrap (the interval depends only on it, never on --threads).
    #[arg(long, default_value_t = crate::hazard::evaluate::DEFAULT_SEED)]
    pub seed: u64,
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
    /// Carry on from an interrupted calibration in DIR (its evaluations.jsonl): evaluations
    /// done are not run again, and the results are those of an uninterrupted run.
    #[arg(long)]
    pub resume: bool,
}

#[derive(Args, Debug)]
pub struct CoverageArgs {
    /// Coverage file (TOML): calibration, replicates, seed, rank_draws, bins, [twin].
    pub coverage: PathBuf,
    /// Output directory: coverage.csv, coverage.md, coverage.png, replicates/NNNN/.
    /// Replicates already complete there are not run again.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Override the number of replicates (`replicates`).
    #[arg(long, value_name = "N")]
    pub replicates: Option<usize>,
}

#[derive(Args, Debug)]
pub struct ObserveArgs {
    /// Scene file (TOML) to run.
    pub scene: PathBuf,
    /// Site folder to write: site.toml, affected.geojson, deposit.geojson, truth.toml.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Seed of every random draw (outline jitter, volume error, runout error).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Move each outline vertex by a random offset of up to this many metres.
    #[arg(long, default_value_t = 0.0, value_name = "M")]
    pub outline_jitter_m: f64,
    /// Relative error R of the deposit volume: ln(volume) drawn from N(ln volume, R), the
    /// noise a calibration's `volume_sigma = R` states.
    #[arg(long, value_name = "R")]
    pub volume_error: Option<f64>,
    /// sd (m) of the runout point along the thalweg, the noise a calibration's
    /// `runout_sigma_m` states: the point is moved by a seeded N(0, σ) draw.
    #[arg(long, value_name = "M")]
    pub runout_error_m: Option<f64>,
    /// Observe the front position along the thalweg at these times (s), e.g. 10,20.
    #[arg(long, value_name = "T,...", value_delimiter = ',')]
    pub front_times: Vec<f64>,
    /// sd (m) of each front position, the noise a calibration's `front_sigma_m` states.
    #[arg(long, value_name = "M", requires = "front_times")]
    pub front_error_m: Option<f64>,
    /// Observe the peak speed and the arrival time at this point (map coordinates, m),
    /// e.g. --point 185,5 (repeatable; named p1, p2, … in the site).
    #[arg(long = "point", value_name = "X,Y", value_parser = parse_xy)]
    pub points: Vec<(f64, f64)>,
    /// sd (m/s) of each point's peak speed: observed only with it.
    #[arg(long, value_name = "S", requires = "points")]
    pub speed_error_m_s: Option<f64>,
    /// sd (s) of each point's arrival time: observed only with it.
    #[arg(long, value_name = "S", requires = "points")]
    pub arrival_error_s: Option<f64>,
    /// Override a scene value by its dotted name, e.g. --set friction.mu=0.2 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Make the site from this raster (.asc or GeoTIFF, any grid in the DEM's CRS) instead of
    /// running the scene: affected where it exceeds --threshold (another model's peak pressure,
    /// or a mapped event rasterised as 1/0). Writes site.toml and affected.geojson.
    #[arg(long, value_name = "RASTER", requires = "threshold", conflicts_with_all = ["seed", "outline_jitter_m", "volume_error", "runout_error_m", "front_times", "front_error_m", "points", "speed_error_m_s", "arrival_error_s", "set"])]
    pub from_raster: Option<PathBuf>,
    /// Threshold of --from-raster, in the raster's unit (e.g. 1.0 for a peak pressure in kPa).
    #[arg(long, value_name = "T", requires = "from_raster")]
    pub threshold: Option<f64>,
    /// With --from-raster: the simulated field a calibration compares with the outline.
    #[arg(long, value_enum, default_value_t = AffectedFieldArg::PeakPressureKpa, requires = "from_raster")]
    pub field: AffectedFieldArg,
}

/// The peak field that defines "affected".
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum AffectedFieldArg {
    /// Peak pressure (kPa).
    #[value(name = "peak_pressure_kpa")]
    PeakPressureKpa,
    /// Peak flow depth (m).
    #[value(name = "peak_depth_m")]
    PeakDepthM,
    /// Peak speed (m/s).
    #[value(name = "peak_speed_m_s")]
    PeakSpeedMS,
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
    /// Compare the runs at this simulated time (s) instead of at rest: each ends there
    /// (`numerics.stop = "time"`), as a published snapshot's volume and front are read.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub at_time_s: Option<f64>,
    /// Override a scene value by its dotted name (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

#[derive(Args, Debug)]
pub struct VerifyArgs {
    /// Two coarse resolutions per case only (a few seconds; what the tests run).
    #[arg(long)]
    pub quick: bool,
    /// Run each configuration again in the f32-state study (the state H, qx, qy rounded to f32
    /// wherever it is stored, the arithmetic f64); verify.md then sets its errors against f64's
    /// under issue #10's rule for an f32 state (within 1 %).
    #[arg(long)]
    pub f32_study: bool,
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

/// Parses `X,Y` (map coordinates, m).
pub fn parse_xy(s: &str) -> Result<(f64, f64)> {
    let bad = || {
        anyhow::anyhow!("--point {s:?}: expected X,Y in map coordinates (m), e.g. --point 185,5")
    };
    let (x, y) = s.split_once(',').ok_or_else(bad)?;
    let (x, y): (f64, f64) = (
        x.trim().parse().map_err(|_| bad())?,
        y.trim().parse().map_err(|_| bad())?,
    );
    if !(x.is_finite() && y.is_finite()) {
        return Err(bad());
    }
    Ok((x, y))
}
