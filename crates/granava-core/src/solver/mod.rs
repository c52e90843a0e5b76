//! The flow solver: one simulation as a pure function from a `Scene` to an `Outcome`. No I/O.
//!
//! Work is done only in the active region: per grid row, the interval of live cells (flowing or
//! moving) dilated by one cell per stage in both directions (mass moves at most one cell per
//! stage), plus the inflow cells while the inflow lasts; resting wet cells outside it still
//! count in the statistics (`region`). Each stage of SSP-RK2 (or the single stage of first order) is:
//! 1. primitive variables over the region (zeros outside it);
//! 2. the limited slopes of every cell, once per direction, into arrays;
//! 3. the y-face fluxes (`kernel`);
//! 4. per row, the x-face fluxes and the cell update: flux differences plus the centred
//!    well-balancing source; with snowballs the number density moves with the same mass
//!    fluxes in the same pass (`snow::NumberRow`).
//!
//! Then, once per step, the inflow hydrograph and the implicit friction (which can stop a flow
//! but never reverse it), and the statistics (peaks, finiteness, positivity and divergence
//! checks, the next region); without inflow, snow processes or `--profile` these are fused into
//! the last update pass. Passes run in parallel by rows, on the run's thread team, when there is
//! enough work; every reduction is done in row order, so the results do not depend on the
//! number of threads.
//!
//! Files, and what may import what: `mod.rs` (this: the public types, `run`, the state `Sim`);
//! `sim` (set-up and the time loop) calls `step` (one step) and `finish` (the step's end per
//! row: `friction`, then the statistics, and their reduction); `context` holds what a row
//! pass of the step's end needs; `step` calls `kernel` (faces, slopes, primitives),
//! `friction`, `finish`, `snow`, `live` and `region`; `metric` is computed at the start and, with
//! `numerics.live_metric`, refreshed by `live` where erosion or deposition moved the bed;
//! `secondary` releases the scene's secondary areas when the flow reaches them (`sim` checks
//! it once per step, only while an area is pending);
//! `curvature` (the centrifugal term of `numerics.curvature`, used by `friction`)
//! imports nothing of the solver; `rows` (the thread team of the row passes and `Sp`, with
//! their `unsafe` and its contract) imports nothing of the solver, `kernel` only `metric` and
//! `lanes` (four numbers at once, for the four-lane faces and cell update), `lanes` nothing;
//! `batch` (independent runs one per core, for calibrations and ensembles) nothing of it.

pub mod batch;
mod context;
mod curvature;
mod finish;
mod friction;
pub mod kernel;
mod lanes;
mod live;
pub mod metric;
mod region;
mod rows;
mod secondary;
mod sim;
mod snow;
mod step;

use crate::scene::Scene;
use finish::Stats;
use kernel::{Bbox, Fields, Flux, SlopeSet};
use metric::Metric;
use region::Region;
pub use rows::PAR_MIN_CELLS;
use step::RowOut;

/// Why a run ended normally.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The moving volume fell below `numerics.stop_moving_fraction` of the volume.
    AtRest,
    KineticEnergy,
    Deposited,
    TEnd,
    /// `numerics.stop_time_s` under the `time` rule.
    Time,
    /// All material left the domain.
    LeftDomain,
    /// `numerics.max_steps` steps were taken before any other stop.
    MaxSteps,
}

/// A run that could not be completed.
#[derive(Debug, thiserror::Error)]
pub enum SolverError {
    #[error(
        "non-finite state (NaN or inf) in cell (column {i}, row {j}) at x = {x:.1} m, y = {y:.1} m, t = {t:.3} s after {steps} steps: the run diverged; try numerics.order = \"first\", a smaller numerics.cfl, or check the friction parameters"
    )]
    NonFinite {
        i: usize,
        j: usize,
        x: f64,
        y: f64,
        t: f64,
        steps: usize,
    },
    #[error(
        "negative depth {h:e} m in cell (column {i}, row {j}) at x = {x:.1} m, y = {y:.1} m, t = {t:.3} s after {steps} steps: the scheme's positivity broke (a stage's waves outran numerics.cfl = {cfl}); lower numerics.cfl or use numerics.order = \"first\""
    )]
    NegativeDepth {
        h: f64,
        i: usize,
        j: usize,
        x: f64,
        y: f64,
        t: f64,
        steps: usize,
        cfl: f64,
    },
    #[error(
        "diverging run: speed {speed:.1} m/s exceeds numerics.max_speed_m_s = {limit} in cell (column {i}, row {j}) at x = {x:.1} m, y = {y:.1} m, t = {t:.3} s; check the friction parameters, or raise the limit if such speeds are physical"
    )]
    Diverged {
        speed: f64,
        limit: f64,
        i: usize,
        j: usize,
        x: f64,
        y: f64,
        t: f64,
    },
    #[error("the scene is inconsistent: {0}")]
    BadScene(String),
}

/// One row of the time series.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SeriesRow {
    pub t_s: f64,
    pub flowing_volume_m3: f64,
    pub deposited_volume_m3: f64,
    pub eroded_volume_m3: f64,
    pub inflow_volume_m3: f64,
    pub max_speed_m_s: f64,
    pub max_depth_m: f64,
    /// Largest snowball fraction c1 in the flow (0 without flocculation).
    pub max_c1: f64,
    /// Mass-weighted mean c1 of the moving material.
    pub mean_c1: f64,
    /// Furthest thalweg position (m) reached by depth above the front threshold; NaN without thalweg.
    pub front_m: f64,
    /// Volume in cells faster than the stop speed (`Scene::stop_speed_m_s`).
    pub moving_volume_m3: f64,
}

/// Fields at a requested time.
#[derive(Clone, Debug)]
pub struct Snapshot {
    pub t_s: f64,
    /// Slope-normal depth (m).
    pub depth: Vec<f64>,
    /// Slope-parallel speed (m/s).
    pub speed: Vec<f64>,
}

/// Volumes (m³) that must balance: flowing + deposited − eroded = released + secondary
/// released + inflow − outflow.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Budget {
    pub released_m3: f64,
    /// Released from secondary areas when the flow reached them.
    pub secondary_released_m3: f64,
    pub inflow_m3: f64,
    pub eroded_m3: f64,
    pub flowing_m3: f64,
    pub deposited_m3: f64,
    /// Left the domain: across the DEM's edge and into NODATA cells.
    pub outflow_m3: f64,
    /// The part of `outflow_m3` that left across the DEM's edge.
    pub outflow_edge_m3: f64,
}

/// The share of its volume a run may lose off the terrain before it is warned about.
pub const OUTFLOW_WARN_FRACTION: f64 = 0.01;

impl Budget {
    /// The part of the outflow that went into NODATA cells (m³).
    pub fn outflow_nodata_m3(&self) -> f64 {
        (self.outflow_m3 - self.outflow_edge_m3).max(0.0)
    }

    /// Everything the run set moving (m³): released, secondary, inflow and eroded.
    pub fn mobilised_m3(&self) -> f64 {
        self.released_m3 + self.secondary_released_m3 + self.inflow_m3 + self.eroded_m3
    }

    /// The fraction of the mobilised volume that left the terrain (0 when nothing moved).
    pub fn outflow_fraction(&self) -> f64 {
        let m = self.mobilised_m3();
        if m > 0.0 { self.outflow_m3 / m } else { 0.0 }
    }

    /// The warning for a run that lost more than [`OUTFLOW_WARN_FRACTION`] of its volume off
    /// the terrain, if it did.
    pub fn outflow_warning(&self) -> Option<String> {
        let f = self.outflow_fraction();
        (f > OUTFLOW_WARN_FRACTION).then(|| {
            format!(
                "LEFT THE TERRAIN: {:.1} % of the volume ({:.0} m³) left the DEM: {:.0} m³ across its edge, {:.0} m³ into NODATA cells. The peak and deposit maps stop where the terrain stops, so they under-state the reach and the deposit: extend the DEM downhill (or fill its NODATA)",
                100.0 * f,
                self.outflow_m3,
                self.outflow_edge_m3,
                self.outflow_nodata_m3()
            )
        })
    }

    /// |flowing + deposited − eroded − released − secondary − inflow + outflow| / (released +
    /// secondary + inflow).
    pub fn rel_error(&self) -> f64 {
        let src = self.released_m3 + self.secondary_released_m3 + self.inflow_m3;
        let r = self.flowing_m3 + self.deposited_m3
            - self.eroded_m3
            - self.released_m3
            - self.secondary_released_m3
            - self.inflow_m3
            + self.outflow_m3;
        if src > 0.0 { r.abs() / src } else { r.abs() }
    }
}

/// What one simulation produced. Rasters are on the DEM grid, row 0 south.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub peak_depth: Vec<f64>,
    pub peak_speed: Vec<f64>,
    /// Peak ρU² (kPa).
    pub peak_pressure_kpa: Vec<f64>,
    /// First time (s) the depth exceeded the front threshold; NaN where never.
    pub arrival_s: Vec<f64>,
    /// Final slope-normal depth of material (m): the deposit once everything has stopped.
    pub final_depth: Vec<f64>,
    pub final_speed: Vec<f64>,
    pub series: Vec<SeriesRow>,
    pub snapshots: Vec<Snapshot>,
    pub budget: Budget,
    pub steps: usize,
    pub simulated_time_s: f64,
    pub stop_reason: StopReason,
    pub max_speed_m_s: f64,
    pub max_depth_m: f64,
    /// Cell updates done (active cells × stages), for throughput figures.
    pub cell_updates: u64,
    /// Peak snowball fraction c1 per cell.
    pub peak_c1: Vec<f64>,
    /// Snowball fraction c1 of the material in each cell at the end.
    pub final_c1: Vec<f64>,
    /// Depth eroded from the snow cover per cell (m, slope-normal).
    pub eroded_depth: Vec<f64>,
    pub max_c1: f64,
    /// When the largest c1 occurred (s).
    pub max_c1_time_s: f64,
    /// Largest over the run of the mass-weighted mean c1 of the moving snow (the paper's Figs.
    /// 6 and 8 plot one c1 per time), and when (s).
    pub max_mean_c1: f64,
    pub max_mean_c1_time_s: f64,
    /// Number-density budget (fresh-snow-equivalent volumes).
    pub number_budget: NumberBudget,
    /// Where the time went, when `RunOptions::profile` asked for it.
    pub profile: Option<Profile>,
    /// Each secondary release area of the scene, in its order.
    pub secondary: Vec<SecondaryOutcome>,
    /// Volume (m³) still moving at the end: cells faster than `stop_speed_m_s`.
    pub moving_volume_m3: f64,
    /// The speed (m/s) above which a cell counted as moving (`Scene::stop_speed_m_s`).
    pub stop_speed_m_s: f64,
}

impl Outcome {
    /// Moving volume over the volume in the domain at the end (0 when the domain is empty).
    pub fn moving_fraction(&self) -> f64 {
        let v = self.budget.flowing_m3 + self.budget.deposited_m3;
        if v > 0.0 {
            (self.moving_volume_m3 / v).min(1.0)
        } else {
            0.0
        }
    }

    /// Whether the run ended with more than 1 % of its volume moving on a limit (`t_end_s`,
    /// `max_steps`) or on the kinetic-energy rule: its outline and deposit are of an
    /// avalanche still under way. A stop at a stated time (`time`, `t_end`) was asked for.
    pub fn unfinished(&self, rule: crate::scene::StopRule) -> bool {
        use crate::scene::StopRule;
        let limit = match self.stop_reason {
            StopReason::TEnd => rule != StopRule::TEnd,
            StopReason::MaxSteps | StopReason::KineticEnergy => true,
            _ => false,
        };
        limit && self.moving_fraction() > crate::scene::UNFINISHED_FRACTION
    }

    /// The warning an unfinished run (`unfinished`) carries, naming what to change.
    pub fn unfinished_warning(&self, num: &crate::scene::Numerics) -> Option<String> {
        if !self.unfinished(num.stop) {
            return None;
        }
        let why = match self.stop_reason {
            StopReason::TEnd => format!("numerics.t_end_s = {} s was reached", num.t_end_s),
            StopReason::MaxSteps => format!("numerics.max_steps = {} was reached", num.max_steps),
            _ => format!(
                "the kinetic-energy rule stopped it (below {} of its peak)",
                num.stop_fraction
            ),
        };
        Some(format!(
            "UNFINISHED: {why} at t = {:.1} s with {:.1} % of the volume ({:.0} m³) still moving faster than {} m/s; its outline, runout and deposit are of an avalanche still under way ({fix})",
            self.simulated_time_s,
            100.0 * self.moving_fraction(),
            self.moving_volume_m3,
            self.stop_speed_m_s,
            fix = match self.stop_reason {
                StopReason::TEnd => "raise numerics.t_end_s",
                StopReason::MaxSteps => "raise numerics.max_steps",
                _ => "use numerics.stop = \"moving_volume\"",
            }
        ))
    }
}

/// What became of a secondary release area.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SecondaryOutcome {
    pub name: String,
    /// Its volume (m³), released or not.
    pub volume_m3: f64,
    /// When the flow reached it and it was released (s); `None` if never.
    pub trigger_time_s: Option<f64>,
}

/// The number-density budget of Eq. 25 in fresh-snow-equivalent volumes ∫ν dV (m³), ν = n∞/n_b:
/// flowing + deposited − eroded + flocculated = released + inflow − outflow.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct NumberBudget {
    pub released_m3: f64,
    /// Released from secondary areas (fresh snow).
    pub secondary_released_m3: f64,
    pub inflow_m3: f64,
    pub eroded_m3: f64,
    pub flowing_m3: f64,
    pub deposited_m3: f64,
    /// Lost to snowball formation.
    pub flocculated_m3: f64,
    pub outflow_m3: f64,
}

impl NumberBudget {
    /// |residual| / (released + inflow + eroded); 0 when snowballs are not tracked.
    pub fn rel_error(&self) -> f64 {
        let r = self.flowing_m3 + self.deposited_m3 - self.eroded_m3 + self.flocculated_m3
            - self.released_m3
            - self.secondary_released_m3
            - self.inflow_m3
            + self.outflow_m3;
        let src = self.released_m3 + self.secondary_released_m3 + self.inflow_m3 + self.eroded_m3;
        if src > 0.0 { r.abs() / src } else { r.abs() }
    }
}

/// Hooks called during a run (progress bars); all no-ops by default.
pub trait Observer {
    fn on_sample(&mut self, _row: &SeriesRow, _t_end_s: f64) {}
}

impl Observer for () {}

/// Extra requests that do not belong to the physics.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Times (s) at which to keep depth and speed fields.
    pub snapshot_times_s: Vec<f64>,
    /// Time each part of the loop (`Outcome::profile`). Friction and statistics then run as a
    /// pass of their own instead of fused into the last update, so that they can be timed: the
    /// same arithmetic, so the same results.
    pub profile: bool,
    /// The slope metric of the scene's DEM, computed once for the runs on it (the members of
    /// an ensemble, the evaluations of a calibration). A run whose DEM differs from it, in
    /// any cell or in its grid, computes its own.
    pub terrain: Option<std::sync::Arc<Terrain>>,
    /// How the conserved state is held: f64, or the f32-state study (`Precision::F32`).
    pub precision: Precision,
}

/// The precision of the conserved state H, qx, qy between the operations of a step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// f64 state and arithmetic: every run of granava.
    #[default]
    F64,
    /// The f32-state study of `granava verify --precision f32`: the arithmetic stays f64, and
    /// every value of H, qx and qy is rounded to the nearest f32 where it is stored (the
    /// release, each stage's cell update, friction, the end of the processes). No f32 solver
    /// holds its state closer to f64's, so this study's errors are what an f32 state costs at
    /// the least. Scenes do not offer it: it misses issue #10's rule for keeping an f32 state
    /// (within 1 % of f64's error on every case of `granava verify`; see
    /// docs/speed-accuracy.md).
    F32,
}

impl Precision {
    /// Rounds `s` to the values the precision holds (nothing in f64).
    #[inline]
    pub(crate) fn hold(self, s: &mut [f64]) {
        if self == Precision::F32 {
            for x in s {
                *x = *x as f32 as f64;
            }
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }
}

/// A DEM's slope metric, computed once, by the first run that asks for it, and shared by the
/// runs on that DEM (`RunOptions::terrain`): the same values each run would compute, so the
/// same results. Made where no run may follow (an ensemble loaded to merge its parts, a
/// calibration loaded to check a posterior), it costs a copy of the DEM only.
pub struct Terrain {
    dem: crate::terrain::Raster<f64>,
    metric: std::sync::OnceLock<Metric>,
}

impl Terrain {
    pub fn new(dem: &crate::terrain::Raster<f64>) -> Self {
        Self {
            dem: dem.clone(),
            metric: std::sync::OnceLock::new(),
        }
    }

    /// The metric, where `dem` is the DEM it is made from (the same grid and the same bits in
    /// every cell, NODATA included).
    fn metric_of(&self, dem: &crate::terrain::Raster<f64>) -> Option<&Metric> {
        let same = self.dem.geom == dem.geom
            && self.dem.data.len() == dem.data.len()
            && self
                .dem
                .data
                .iter()
                .zip(&dem.data)
                .all(|(a, b)| a.to_bits() == b.to_bits());
        same.then(|| self.metric.get_or_init(|| Metric::new(&self.dem)))
    }
}

impl std::fmt::Debug for Terrain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Terrain({} × {} cells)",
            self.dem.geom.ncols, self.dem.geom.nrows
        )
    }
}

/// Wall time (s) spent in each part of the time loop, summed over the run (`--profile`).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Profile {
    /// Primitive variables, limited slopes and y-face fluxes (`prepare`), both stages.
    pub primitives_slopes_yfaces_s: f64,
    /// x-face fluxes and the cell update, both stages, rejected steps included.
    pub xfaces_update_s: f64,
    /// Implicit friction.
    pub friction_s: f64,
    /// Peaks, arrival, finiteness and divergence checks, kinetic energy and volumes.
    pub statistics_s: f64,
    /// Number-density transport, flocculation, erosion, deposition and the inflow.
    pub processes_s: f64,
    /// Reductions in row order, the next active region, the still-cell marks.
    pub region_s: f64,
    /// Everything else in `solver::run`: set-up (metric, arrays), samples, snapshots, outputs.
    pub other_s: f64,
    /// Steps retried with a smaller time step after the CFL check.
    pub cfl_retries: usize,
    /// Mean active cells per stage.
    pub mean_active_cells: f64,
}

/// Runs one simulation.
pub fn run(
    scene: &Scene,
    opts: &RunOptions,
    obs: &mut dyn Observer,
) -> Result<Outcome, SolverError> {
    Sim::new(scene, opts)?.run(obs)
}

/// The state of one run: the scene, the metric, the conserved fields of both stages, the
/// primitives, slopes and fluxes of the stage being computed, the region, the peaks and the
/// bookkeeping. Its methods live in the files named in the module doc.
struct Sim<'a> {
    sc: &'a Scene,
    opts: &'a RunOptions,
    /// The metric: `RunOptions::terrain`'s where it fits, copied before `live` first changes it.
    m: std::borrow::Cow<'a, Metric>,
    /// The bed, moved by erosion and deposition (`snow.rs`).
    bed: Vec<f64>,
    /// The bed's curvature, with `numerics.curvature` (`curvature.rs`).
    curv: Option<curvature::Curvature>,
    /// The metric's bed and the cells due a refresh, with `numerics.live_metric` (`live.rs`).
    live: Option<live::LiveBed>,
    thr: Vec<f64>,
    /// The forest's drag coefficient c_res per cell, with `[[resistance]]`: set to 0 where the
    /// forest is destroyed (`finish.rs`), so it stays destroyed.
    res: Option<Vec<f64>>,
    /// √g·μ_rest·Δx for the static-face rule of `kernel::face_flux`.
    static_limit: f64,
    /// Cells without momentum at the start of the step.
    still: Vec<bool>,
    a: Fields,
    /// Primitive state of the stage being computed: flowing depth, u, v.
    prim: Fields,
    /// Rows/intervals where `prim` was last written (outside them it is zero).
    prim_lo: Vec<usize>,
    prim_hi: Vec<usize>,
    prim_j: (usize, usize),
    sx: SlopeSet,
    sy: SlopeSet,
    b: Fields,
    fx: Vec<Flux>,
    fy: Vec<Flux>,
    reg: Region,
    xrow: Vec<RowOut>,
    yrow: Vec<RowOut>,
    srow: Vec<Stats>,
    inflow_box: Option<Bbox>,
    peak_depth: Vec<f64>,
    peak_speed: Vec<f64>,
    peak_p: Vec<f64>,
    arrival: Vec<f64>,
    speed: Vec<f64>,
    t: f64,
    dt_next: f64,
    steps: usize,
    /// Volume that left the domain (m³), and the part of it across the grid's edge.
    outflow: f64,
    outflow_edge: f64,
    /// The last x- and y-face passes' outflow rates across the grid's edge (m³/s).
    edge_rate: (f64, f64),
    cell_updates: u64,
    /// Snowballs, erosion and deposition (`snow.rs`).
    snow: snow::SnowState,
    /// Timings, with `RunOptions::profile`.
    prof: Option<Profile>,
    /// The threads of the row passes (`rows.rs`), for the whole run.
    team: rows::Team,
    /// Secondary release areas (`secondary.rs`), when the scene has any.
    sec: Option<secondary::SecState>,
}
