//! Resolution study: one scene at a ladder of cell sizes, outcome against cost, so a user can
//! see which resolution a calibration or an ensemble needs.

use std::path::Path;
use std::time::Instant;

use granava_core::measure;
use granava_core::solver::{self, RunOptions, SolverError};
use granava_files::config::{self, ConfigError};

/// One rung of the ladder: the run's state where it ended (at rest, or at the stated time of
/// `--at-time-s`, which is how the paper's volumes and fronts at 200 s and 300 s are compared).
#[derive(Clone, Debug, serde::Serialize)]
pub struct ResolutionRow {
    pub cell_m: f64,
    pub cells: usize,
    pub steps: usize,
    pub wall_time_s: f64,
    /// Simulated time (s) at the end, and why it ended there.
    pub simulated_time_s: f64,
    pub stop_reason: solver::StopReason,
    /// The front: the runout along the thalweg (m).
    pub runout_m: Option<f64>,
    pub affected_area_m2: f64,
    /// The avalanche's volume (m³), flowing + deposited: the paper's "volume" at a time.
    pub volume_m3: f64,
    pub deposited_volume_m3: f64,
    pub eroded_volume_m3: f64,
    /// Volume (m³) in cells faster than the stop speed at the end.
    pub moving_volume_m3: f64,
    pub max_speed_m_s: f64,
    pub mass_balance_rel_error: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum ResolutionError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("at {cell_m} m cells: {source}")]
    Solver { cell_m: f64, source: SolverError },
    #[error("cell sizes must be positive numbers of metres, got {0}")]
    BadCell(f64),
}

/// Runs the scene at each cell size: DEM scenes are resampled (`terrain.resample_m`),
/// synthetic ones rebuilt (`terrain.synthetic.cell_m`). `progress` hears each size as it starts.
pub fn study(
    scene: &Path,
    overrides: &[(String, toml::Value)],
    cells: &[f64],
    progress: &mut dyn FnMut(f64),
) -> Result<Vec<ResolutionRow>, ResolutionError> {
    let base = config::read_scene_file(scene, overrides)?;
    let key = if base.terrain.dem.is_some() {
        "terrain.resample_m"
    } else {
        "terrain.synthetic.cell_m"
    };
    let mut rows = Vec::new();
    for &cell in cells {
        if !(cell.is_finite() && cell > 0.0) {
            return Err(ResolutionError::BadCell(cell));
        }
        progress(cell);
        let mut ov = overrides.to_vec();
        ov.push((key.to_string(), toml::Value::Float(cell)));
        let (sf, sc) = config::load_scene(scene, &ov)?;
        let t0 = Instant::now();
        let out = solver::run(&sc, &RunOptions::default(), &mut ()).map_err(|source| {
            ResolutionError::Solver {
                cell_m: cell,
                source,
            }
        })?;
        let wall = t0.elapsed().as_secs_f64();
        let mask = measure::affected_mask(&out, sf.output.pressure_threshold_kpa);
        rows.push(ResolutionRow {
            cell_m: sc.dem.geom.cell,
            cells: sc.dem.geom.len(),
            steps: out.steps,
            wall_time_s: wall,
            simulated_time_s: out.simulated_time_s,
            stop_reason: out.stop_reason,
            runout_m: measure::runout_m(&sc, &mask),
            affected_area_m2: measure::affected_area_m2(&sc, &mask),
            volume_m3: out.budget.flowing_m3 + out.budget.deposited_m3,
            deposited_volume_m3: out.budget.deposited_m3,
            eroded_volume_m3: out.budget.eroded_m3,
            moving_volume_m3: out.moving_volume_m3,
            max_speed_m_s: out.max_speed_m_s,
            mass_balance_rel_error: out.budget.rel_error(),
        });
    }
    Ok(rows)
}

/// Relative difference (%) of each outcome from the finest rung, for the chart.
pub fn relative_to_finest(rows: &[ResolutionRow]) -> Vec<(String, Vec<f64>, Vec<f64>)> {
    let Some(fine) = rows.iter().min_by(|a, b| a.cell_m.total_cmp(&b.cell_m)) else {
        return vec![];
    };
    let rel = |v: f64, r: f64| if r != 0.0 { 100.0 * (v - r) / r } else { 0.0 };
    let wall: Vec<f64> = rows.iter().map(|r| r.wall_time_s).collect();
    let mut out = vec![];
    if let Some(rf) = fine.runout_m {
        out.push((
            "runout".to_string(),
            wall.clone(),
            rows.iter()
                .map(|r| rel(r.runout_m.unwrap_or(f64::NAN), rf))
                .collect(),
        ));
    }
    out.push((
        "affected area".to_string(),
        wall.clone(),
        rows.iter()
            .map(|r| rel(r.affected_area_m2, fine.affected_area_m2))
            .collect(),
    ));
    out.push((
        "volume".to_string(),
        wall.clone(),
        rows.iter()
            .map(|r| rel(r.volume_m3, fine.volume_m3))
            .collect(),
    ));
    out.push((
        "deposited volume".to_string(),
        wall,
        rows.iter()
            .map(|r| rel(r.deposited_volume_m3, fine.deposited_volume_m3))
            .collect(),
    ));
    out
}
