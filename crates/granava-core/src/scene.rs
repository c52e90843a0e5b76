//! A scene resolved into arrays: what the solver needs, with every default filled in and every
//! file already read. Built by `config`; the solver only reads it.

use serde::{Deserialize, Serialize};

use crate::physics::Friction;
use crate::physics::processes::{Deposition, Erosion, Snow};
use crate::terrain::{Polygon, Polyline, Raster};

/// Spatial order of the reconstruction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Order {
    /// Piecewise-constant depth and velocity (the free surface is still reconstructed linearly so
    /// that thin layers on steep slopes feel the right gravity); forward Euler in time.
    First,
    /// MUSCL (minmod) on depth, free surface and velocity; SSP-RK2 (Heun) in time.
    #[default]
    Second,
}

impl Order {
    /// Stages per time step (Euler: 1; SSP-RK2: 2).
    pub fn stages(self) -> usize {
        match self {
            Order::First => 1,
            Order::Second => 2,
        }
    }
}

/// When a run ends (besides `t_end_s` and `max_steps`, the limits that always end it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StopRule {
    /// The moving volume (cells faster than the stop speed, `Numerics::stop_speed`) has fallen
    /// below `stop_moving_fraction` of the volume in the domain: the avalanche is at rest.
    #[default]
    MovingVolume,
    /// Flowing kinetic energy has fallen below `stop_fraction` of its peak (AvaFrame's rule).
    KineticEnergy,
    /// Every cell is at rest.
    Deposited,
    /// Run to `t_end_s`.
    TEnd,
    /// Run to `stop_time_s` (a published snapshot's time), whatever still moves.
    Time,
}

/// Speed (m/s) above which a cell counts as moving for the `moving_volume` stop rule when the
/// scene has no deposition speed U_min.
pub const DEFAULT_STOP_SPEED_M_S: f64 = 0.1;
/// Moving fraction of the volume above which a run that ended on a limit (`t_end_s`,
/// `max_steps`) or on the kinetic-energy rule is reported as unfinished.
pub const UNFINISHED_FRACTION: f64 = 0.01;

/// Numerical settings. Defaults are the ones the verification suite was run with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Numerics {
    /// Courant number for the adaptive step (2-D positivity needs ≤ 0.5). Default 0.45.
    pub cfl: f64,
    /// Spatial order. Default second.
    pub order: Order,
    /// Depth (m, slope-normal) below which a cell sends no flux and counts as dry. Default 0.01.
    pub h_min_m: f64,
    /// Simulated time limit (s): a run still moving then ends unfinished and says so. Default
    /// 3600, which every shipped scene reaches rest well within.
    pub t_end_s: f64,
    /// Stop rule. Default moving_volume.
    pub stop: StopRule,
    /// Fraction of peak kinetic energy for the kinetic_energy rule. Default 0.01.
    pub stop_fraction: f64,
    /// Fraction of the volume in the domain below which the moving volume counts as at rest
    /// (moving_volume rule), in (0, 1). Default 0.001.
    pub stop_moving_fraction: f64,
    /// Speed (m/s, slope-parallel) above which a cell counts as moving. Unset: the deposition
    /// speed U_min (`deposition.u_min_m_s`) where the scene deposits, else 0.1.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop_speed_m_s: Option<f64>,
    /// Time (s) at which the `time` rule ends the run, at most `t_end_s`; read only by it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stop_time_s: Option<f64>,
    /// Sampling interval of the time series (s). Default 1.
    pub series_interval_s: f64,
    /// A speed above this (m/s) is reported as a diverging run. Default 300.
    pub max_speed_m_s: f64,
    /// Steps after which the run ends (stop reason `max_steps`), whatever the stop rule: a
    /// budget against a `t_end_s` that would run for days. Default 10,000,000.
    pub max_steps: u64,
    /// The centrifugal term of the bed curvature along the flow in the basal normal stress:
    /// g cosθ → g cosθ + κu², clipped at 0 (`solver/curvature.rs`). Default false.
    pub curvature: bool,
    /// Recompute the slope metric (cos θ, tan θ, pressure coefficients, bed stretch, curvature)
    /// where erosion or deposition has moved the bed by more than `metric_refresh_fraction` of
    /// the cell's relief (`solver/live.rs`). Default false: the metric of the initial DEM.
    pub live_metric: bool,
    /// Fraction of a cell's relief (Δx tanθ, at least Δx tan 1°) that its bed may move before
    /// the live metric is refreshed around it, in (0, 1]. Default 0.1.
    pub metric_refresh_fraction: f64,
}

impl Default for Numerics {
    fn default() -> Self {
        Self {
            cfl: 0.45,
            order: Order::Second,
            h_min_m: 0.01,
            t_end_s: 3600.0,
            stop: StopRule::MovingVolume,
            stop_fraction: 0.01,
            stop_moving_fraction: 0.001,
            stop_speed_m_s: None,
            stop_time_s: None,
            series_interval_s: 1.0,
            max_speed_m_s: 300.0,
            max_steps: 10_000_000,
            curvature: false,
            live_metric: false,
            metric_refresh_fraction: 0.1,
        }
    }
}

/// A `[numerics]` value out of its range: `numerics.<key> <why>, got <value>` (a missing
/// value, NaN here, says only what is wanted).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("numerics.{key} {why}{}", got(*.value))]
pub struct NumericsError {
    pub key: &'static str,
    /// The allowed range, as a phrase ("must be in (0, 1)").
    pub why: &'static str,
    pub value: f64,
}

fn got(value: f64) -> String {
    if value.is_nan() {
        String::new()
    } else {
        format!(", got {value}")
    }
}

impl Numerics {
    /// When the run ends at the latest (s): `stop_time_s` under the `time` rule, else `t_end_s`.
    pub fn end_time_s(&self) -> f64 {
        match (self.stop, self.stop_time_s) {
            (StopRule::Time, Some(ts)) => ts.min(self.t_end_s),
            _ => self.t_end_s,
        }
    }

    /// Checks every value against its range; the error names the first one outside.
    pub fn validate(&self) -> Result<(), NumericsError> {
        let bad = |key: &'static str, why: &'static str, value: f64| {
            Err(NumericsError { key, why, value })
        };
        if !(self.cfl > 0.0 && self.cfl <= 0.5) {
            return bad(
                "cfl",
                "must be in (0, 0.5] (2-D positivity limit)",
                self.cfl,
            );
        }
        if !(self.h_min_m > 0.0 && self.h_min_m < 1.0) {
            return bad("h_min_m", "must be in (0, 1) m", self.h_min_m);
        }
        if !(self.t_end_s > 0.0 && self.t_end_s.is_finite()) {
            return bad(
                "t_end_s",
                "must be a positive number of seconds",
                self.t_end_s,
            );
        }
        if !(self.stop_fraction > 0.0 && self.stop_fraction < 1.0) {
            return bad("stop_fraction", "must be in (0, 1)", self.stop_fraction);
        }
        if !(self.stop_moving_fraction > 0.0 && self.stop_moving_fraction < 1.0) {
            return bad(
                "stop_moving_fraction",
                "must be a fraction of the volume in (0, 1)",
                self.stop_moving_fraction,
            );
        }
        if let Some(v) = self.stop_speed_m_s
            && !(v > 0.0 && v.is_finite())
        {
            return bad("stop_speed_m_s", "must be a positive speed in m/s", v);
        }
        match (self.stop, self.stop_time_s) {
            (StopRule::Time, None) => {
                return bad(
                    "stop_time_s",
                    "must be set with stop = \"time\" (the time the run ends, s)",
                    f64::NAN,
                );
            }
            (StopRule::Time, Some(ts)) if !(ts > 0.0 && ts <= self.t_end_s) => {
                return bad(
                    "stop_time_s",
                    "must be a positive time no later than numerics.t_end_s",
                    ts,
                );
            }
            (StopRule::Time, Some(_)) => {}
            (_, Some(ts)) => {
                return bad(
                    "stop_time_s",
                    "is read only with stop = \"time\": remove it or set stop = \"time\"",
                    ts,
                );
            }
            (_, None) => {}
        }
        if !(self.series_interval_s > 0.0 && self.series_interval_s.is_finite()) {
            return bad(
                "series_interval_s",
                "must be a positive number of seconds",
                self.series_interval_s,
            );
        }
        if !(self.max_speed_m_s > 0.0) {
            return bad("max_speed_m_s", "must be positive", self.max_speed_m_s);
        }
        if self.max_steps == 0 {
            return bad("max_steps", "must be at least 1", 0.0);
        }
        if !(self.metric_refresh_fraction > 0.0 && self.metric_refresh_fraction <= 1.0) {
            return bad(
                "metric_refresh_fraction",
                "must be a fraction of a cell's relief in (0, 1]",
                self.metric_refresh_fraction,
            );
        }
        Ok(())
    }
}

/// An inflow hydrograph on a line segment (the paper's boundary condition): material enters the
/// cells the segment crosses at `unit_discharge_m2_s` per metre of segment, moving at
/// `unit_discharge / depth` in `direction`, for `duration_s`.
#[derive(Clone, Debug)]
pub struct Inflow {
    /// (cell index, length of segment in that cell in m); lengths sum to the segment width.
    pub cells: Vec<(usize, f64)>,
    pub width_m: f64,
    pub depth_m: f64,
    pub unit_discharge_m2_s: f64,
    pub duration_s: f64,
    /// Unit horizontal direction of the inflow velocity.
    pub direction: (f64, f64),
    /// The inflow segment (map coordinates, m), for maps.
    pub segment: [(f64, f64); 2],
}

impl Inflow {
    /// Volume that has entered by time t (m³).
    pub fn volume_until(&self, t: f64) -> f64 {
        self.unit_discharge_m2_s * self.width_m * t.clamp(0.0, self.duration_s)
    }
}

/// A secondary release area (AvaFrame's `secRelArea`): snow at rest that is released, added to
/// the flow as fresh snow at rest, when the flow first reaches it.
#[derive(Clone, Debug)]
pub struct SecondaryRelease {
    /// What names it in `summary.json` (its polygon and file).
    pub name: String,
    /// (cell index, slope-normal thickness released there in m), cells with thickness > 0.
    pub cells: Vec<(usize, f64)>,
    /// Slope-normal flow depth (m) in any of its cells that triggers it.
    pub trigger_depth_m: f64,
    /// Its outline, for maps.
    pub outline: Polygon,
}

/// Everything one simulation needs.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Bed elevation (m); NaN cells are outside the domain (open boundary).
    pub dem: Raster<f64>,
    /// Initial slope-normal release depth per cell (m).
    pub release_depth: Vec<f64>,
    /// Release outlines, for maps.
    pub release_outline: Vec<Polygon>,
    /// Secondary release areas, released when the flow reaches them; none by default.
    pub secondary: Vec<SecondaryRelease>,
    pub inflow: Option<Inflow>,
    /// Erodible snow depth per cell (m, slope-normal); zero where none.
    pub erodible_depth: Vec<f64>,
    pub friction: Friction,
    pub numerics: Numerics,
    /// Flow density ρ (kg/m³) for pressure ρU².
    pub density_kg_m3: f64,
    /// Thalweg for front position and runout.
    pub thalweg: Option<Polyline>,
    /// Distance along the thalweg (m) of each cell within the runout corridor, NaN outside.
    pub thalweg_s: Option<Vec<f64>>,
    /// Depth (m) above which a cell counts as reached by the flow (arrival, front).
    pub front_depth_m: f64,
    /// Snow temperature and flocculation (acts with the granular law).
    pub snow: Snow,
    /// Erosion at the head (acts where `erodible_depth` > 0).
    pub erosion: Erosion,
    /// Deposition of slow plugs.
    pub deposition: Deposition,
    /// Forest (resistance areas): a velocity-squared drag in the implicit friction step;
    /// `None` when the scene has no `[[resistance]]`, so the solver does no work for it.
    pub resistance: Option<Resistance>,
    /// The dams burnt into `dem` (already part of the bed), for maps and the summary.
    pub dams: Vec<Dam>,
}

/// Resistance areas (forest), after AvaFrame com1DFA's default `ResistanceModel`: a drag
/// τ_res = ρ c_res |u|² per unit bed area, against the slope-parallel velocity
/// (`avaframe/com1DFA/DFAfunctionsCython.pyx`, `computeResForce`; `cResH` = 0.01 in
/// `com1DFACfg.ini`).
#[derive(Clone, Debug)]
pub struct Resistance {
    /// c_res per cell (dimensionless); 0 outside the areas.
    pub coefficient: Vec<f64>,
    /// Slope-normal depth (m) above which the forest of a cell is destroyed and stops acting,
    /// for the rest of the run (AvaFrame's `forestThMax`); infinite: never.
    pub destroy_depth_m: f64,
    /// Slope-parallel speed (m/s) above which the forest is destroyed (AvaFrame's
    /// `forestVMax`); infinite: never.
    pub destroy_speed_m_s: f64,
    /// The area outlines, for maps.
    pub outline: Vec<Polygon>,
}

/// A dam (a wall along a line) as burnt into the DEM.
#[derive(Clone, Debug)]
pub struct Dam {
    pub line: Polyline,
    /// Volume added to the DEM (m³): Σ (raised − ground) over the cells, times the cell area.
    pub volume_m3: f64,
}

/// Cell updates per second above which no machine granava runs on goes (a 64-core node runs
/// about 10⁹): the run-length estimate divides by it, so that it is a lower bound.
const FASTEST_CELL_UPDATES_PER_S: f64 = 1e9;

impl Scene {
    /// The warning, before a run to its end time (`numerics.stop` "t_end" or "time"), that it
    /// cannot get there within `numerics.max_steps` or would take more than an hour: steps
    /// counted at the release's gravity-wave speed √(g h), the slowest a flow on it goes, over
    /// the released cells alone, at the fastest rate of any machine: all lower bounds.
    pub fn run_length_warning(&self) -> Option<String> {
        let num = &self.numerics;
        if !matches!(num.stop, StopRule::TEnd | StopRule::Time) {
            return None;
        }
        let h = self.release_depth.iter().fold(0.0f64, |a, b| a.max(*b));
        let h = match &self.inflow {
            Some(i) => h.max(i.depth_m),
            None => h,
        };
        let cells = self
            .release_depth
            .iter()
            .filter(|d| **d > 0.0)
            .count()
            .max(1) as f64;
        let speed = (crate::physics::G * h).sqrt();
        let steps = num.end_time_s() * speed / (num.cfl * self.dem.geom.cell);
        let key = if num.stop == StopRule::Time {
            "numerics.stop_time_s"
        } else {
            "numerics.t_end_s"
        };
        if steps > num.max_steps as f64 {
            return Some(format!(
                "{key} = {} s needs at least {steps:.3e} steps at this release's wave speed, more than numerics.max_steps = {}: the run will stop there, unfinished, after computing all of them. Lower {key}, or use numerics.stop = \"moving_volume\" to end when the snow is at rest",
                num.end_time_s(),
                num.max_steps
            ));
        }
        let wall_s = steps * cells / FASTEST_CELL_UPDATES_PER_S;
        (wall_s > 3600.0).then(|| {
            format!(
                "{key} = {} s implies at least {steps:.3e} steps over {cells:.0} cells: more than {:.1} hours even on the fastest machine. Lower {key}, or use numerics.stop = \"moving_volume\" to end when the snow is at rest",
                num.end_time_s(),
                wall_s / 3600.0
            )
        })
    }

    /// The volume (m³) the primary and secondary releases hold: slope-normal thickness over
    /// cosθ (the cell's `terrain::gradient`, as the solver's metric) times the cell area. It is
    /// AvaFrame's release volume (`com1DFA.fetchRelVolume`: thickness times the cell's surface
    /// area, secondary areas included), by which `samosat`'s `auto` chooses its calibration.
    pub fn release_volume_m3(&self) -> f64 {
        let g = &self.dem.geom;
        let per_cell = |c: usize, h: f64| {
            let (gx, gy) = crate::terrain::gradient(&self.dem, c % g.ncols, c / g.ncols);
            h * (1.0 + gx * gx + gy * gy).sqrt()
        };
        let primary: f64 = (self.release_depth.iter().enumerate())
            .filter(|(_, h)| **h > 0.0)
            .map(|(c, h)| per_cell(c, *h))
            .sum();
        let secondary: f64 = (self.secondary.iter().flat_map(|s| s.cells.iter()))
            .map(|&(c, h)| per_cell(c, h))
            .sum();
        (primary + secondary) * g.cell * g.cell
    }

    /// Chooses what in the friction law depends on the release (samosAT's calibration by
    /// `release_volume_m3`, at `density_kg_m3`); a scene read from a file has it chosen, one
    /// built in code calls this before it runs (the solver refuses it otherwise).
    pub fn resolve_friction(&mut self) {
        if matches!(self.friction, Friction::Samosat(_)) {
            let v = self.release_volume_m3();
            self.friction.resolve(v, self.density_kg_m3);
        }
    }

    /// Whether snowballs form: the granular law with flocculation on.
    pub fn flocculates(&self) -> bool {
        self.snow.flocculation && matches!(self.friction, Friction::Granular(_))
    }
    /// Whether slow plugs deposit: as configured, or by default with the granular law only.
    pub fn deposits(&self) -> bool {
        self.deposition
            .enabled
            .unwrap_or(matches!(self.friction, Friction::Granular(_)))
    }
    /// Speed (m/s) above which a cell counts as moving (`numerics.stop_speed_m_s`): unset, the
    /// deposition speed U_min where the scene deposits (and it is positive), else 0.1.
    pub fn stop_speed_m_s(&self) -> f64 {
        self.numerics.stop_speed_m_s.unwrap_or(
            if self.deposits() && self.deposition.u_min_m_s > 0.0 {
                self.deposition.u_min_m_s
            } else {
                DEFAULT_STOP_SPEED_M_S
            },
        )
    }
    /// Whether the bed erodes: enabled, and some erodible snow in the scene.
    pub fn erodes(&self) -> bool {
        self.erosion.enabled && self.erodible_depth.iter().any(|d| *d > 0.0)
    }
}
