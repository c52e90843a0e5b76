//! The closed-form verification suite behind `granava verify`: every case of [`crate::verify`]
//! at a ladder of resolutions and both scheme orders, timed, with its errors; the outputs
//! `verify.csv`, `speed_accuracy.png` and `verify.md`, and the accuracy-per-time targets.
//!
//! granava computes in f64. `--precision f32` adds the f32-state study (`Precision::F32`): each
//! configuration again with its state held in f32, and `verify.md` then sets each case's errors
//! against f64's under issue #10's rule for keeping an f32 state (within 1 %).

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use super::{Comparison, DamBreak, SavageHutterCap, SlidingBlock, UniformFlow, errors, lake_scene};
use granava_core::numfmt::sci_or_empty;
use granava_core::scene::{Order, Scene};
use granava_core::solver::{self, Outcome, Precision, RunOptions, SolverError};
use granava_files::io::{self, IoError};
use granava_files::plot::{self, Curve, PlotError};

/// Depth (m) of the contour whose position is the front (dam break and caps).
pub const FRONT_DEPTH_M: f64 = 0.05;

/// A case of the suite.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Case {
    /// Dam break on a 35° incline with Coulomb δ = 25°, h0 = 1 m, compared at t = 5 s.
    DamBreak,
    /// 1-D Savage–Hutter cap, 35° incline, δ = 25°, h0 = 1 m, L0 = 20 m, t = 4 s.
    Cap1d,
    /// Radial (2-D) Savage–Hutter cap, 35° incline, δ = 0, h0 = 1 m, L0 = 10 m, t = 4 s.
    Cap2d,
    /// Sliding block on a 30° plane onto flat ground, μ = tan 20°.
    SlidingBlock,
    /// Frictionless lake at rest on a plane oblique to the grid, with a shore, 20 s.
    LakeAtRest,
    /// Uniform dry granular flow, 2.5 m on 30°, 60 s.
    UniformFlow,
}

impl Case {
    pub const ALL: [Case; 6] = [
        Case::DamBreak,
        Case::Cap1d,
        Case::Cap2d,
        Case::SlidingBlock,
        Case::LakeAtRest,
        Case::UniformFlow,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Case::DamBreak => "dam_break",
            Case::Cap1d => "cap_1d",
            Case::Cap2d => "cap_2d",
            Case::SlidingBlock => "sliding_block",
            Case::LakeAtRest => "lake_at_rest",
            Case::UniformFlow => "uniform_flow",
        }
    }
    /// Cell sizes (m) of the ladder.
    pub fn ladder(self, quick: bool) -> &'static [f64] {
        match (self, quick) {
            (Case::DamBreak | Case::Cap1d, false) => &[2.0, 1.0, 0.5, 0.25, 0.125, 0.0625],
            (Case::Cap2d, false) => &[2.0, 1.0, 0.5, 0.25],
            (Case::SlidingBlock | Case::LakeAtRest, false) => &[2.0, 1.0, 0.5, 0.25],
            (Case::UniformFlow, false) => &[8.0, 4.0, 2.0, 1.0],
            (Case::UniformFlow, true) => &[8.0, 4.0],
            (_, true) => &[2.0, 1.0],
        }
    }
}

/// One run of the suite.
#[derive(Clone, Copy, Debug)]
pub struct Config {
    pub case: Case,
    pub dx: f64,
    pub order: Order,
    pub precision: Precision,
}

impl Config {
    pub fn label(&self) -> String {
        format!(
            "{} dx={} {} {}",
            self.case.name(),
            self.dx,
            order_name(self.order),
            self.precision.name()
        )
    }

    fn opts(&self) -> RunOptions {
        RunOptions {
            precision: self.precision,
            ..RunOptions::default()
        }
    }
}

pub fn order_name(o: Order) -> &'static str {
    match o {
        Order::First => "first",
        Order::Second => "second",
    }
}

/// Every configuration of the suite, in the order they run: each in the `precisions` asked,
/// one after the other.
pub fn configs(quick: bool, precisions: &[Precision]) -> Vec<Config> {
    let mut v = vec![];
    for case in Case::ALL {
        for order in [Order::First, Order::Second] {
            for &dx in case.ladder(quick) {
                for &precision in precisions {
                    v.push(Config {
                        case,
                        dx,
                        order,
                        precision,
                    });
                }
            }
        }
    }
    v
}

/// One row of `verify.csv`. Empty (None) where the case has no such quantity (see verify.md).
#[derive(Clone, Debug, serde::Serialize)]
pub struct SuiteRow {
    pub case: &'static str,
    /// Cell size (m): along the slope on inclines, horizontal on DEMs.
    pub resolution_m: f64,
    pub order: &'static str,
    pub precision: &'static str,
    /// Wall time of the solver run alone (s).
    pub wall_time_s: f64,
    pub cells: usize,
    pub steps: usize,
    pub h_rel_l1: Option<f64>,
    pub h_rel_l2: Option<f64>,
    pub h_rel_linf: Option<f64>,
    pub hu_rel_l1: Option<f64>,
    pub hu_rel_l2: Option<f64>,
    pub hu_rel_linf: Option<f64>,
    /// Numerical − exact front position (m); for the sliding block the centre-of-mass travel
    /// minus the energy line's.
    pub front_error_m: Option<f64>,
    /// Relative mass-budget residual.
    pub mass_error: f64,
    /// Relative speed error: uniform flow's middle against the uniform-flow speed; the sliding
    /// block's mean plug speed against a·t.
    pub speed_rel_error: Option<f64>,
    /// Largest speed of the run (m/s); the lake at rest's error measure.
    pub max_speed_m_s: f64,
}

/// A failure of the suite; I/O errors name their file.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    #[error("verification case {case}: {source}")]
    Solver {
        case: String,
        #[source]
        source: SolverError,
    },
    #[error("verification case {case}: {msg}")]
    Case { case: String, msg: String },
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(transparent)]
    Plot(#[from] PlotError),
}

fn timed(c: &Config, sc: &Scene, opts: &RunOptions) -> Result<(Outcome, f64), SuiteError> {
    let t0 = Instant::now();
    let out = solver::run(sc, opts, &mut ()).map_err(|source| SuiteError::Solver {
        case: c.label(),
        source,
    })?;
    Ok((out, t0.elapsed().as_secs_f64()))
}

/// Runs one configuration and compares it with its closed form.
pub fn run_config(c: &Config) -> Result<SuiteRow, SuiteError> {
    let mut row = empty_row(c);
    let cmp = match c.case {
        Case::DamBreak => Some(run_dam_break(c, &mut row)?),
        Case::Cap1d | Case::Cap2d => Some(run_cap(c, &mut row)?),
        Case::SlidingBlock => {
            run_sliding_block(c, &mut row)?;
            None
        }
        Case::LakeAtRest => {
            run_lake_at_rest(c, &mut row)?;
            None
        }
        Case::UniformFlow => {
            run_uniform_flow(c, &mut row)?;
            None
        }
    };
    if let Some(cmp) = cmp {
        set_h(&mut row, cmp.h);
        row.hu_rel_l1 = Some(cmp.hu.rel_l1);
        row.hu_rel_l2 = Some(cmp.hu.rel_l2);
        row.hu_rel_linf = Some(cmp.hu.rel_linf);
        row.front_error_m = Some(cmp.front_error_m);
    }
    Ok(row)
}

/// The row of `c` before it has run: no errors, no cost.
fn empty_row(c: &Config) -> SuiteRow {
    SuiteRow {
        case: c.case.name(),
        resolution_m: c.dx,
        order: order_name(c.order),
        precision: c.precision.name(),
        wall_time_s: 0.0,
        cells: 0,
        steps: 0,
        h_rel_l1: None,
        h_rel_l2: None,
        h_rel_linf: None,
        hu_rel_l1: None,
        hu_rel_l2: None,
        hu_rel_linf: None,
        front_error_m: None,
        mass_error: 0.0,
        speed_rel_error: None,
        max_speed_m_s: 0.0,
    }
}

/// [`Case::DamBreak`]: h and hu along one row at t = 5 s.
fn run_dam_break(c: &Config, row: &mut SuiteRow) -> Result<Comparison, SuiteError> {
    let db = DamBreak::standard();
    let t = 5.0;
    let (sc, xis) = db.scene(c.dx, 4, c.order, t);
    let (out, wall) = timed(c, &sc, &c.opts())?;
    let nx = sc.dem.geom.ncols;
    // Row 1 (the scene is uniform across).
    let r = nx..2 * nx;
    let cmp = db.compare(
        &xis,
        &out.final_depth[r.clone()],
        &out.final_speed[r],
        t,
        FRONT_DEPTH_M,
    );
    fill_run(row, &sc, &out, wall);
    Ok(cmp)
}

/// [`Case::Cap1d`] and [`Case::Cap2d`]: h and hu over the grid at t = 4 s.
fn run_cap(c: &Config, row: &mut SuiteRow) -> Result<Comparison, SuiteError> {
    let radial = c.case == Case::Cap2d;
    let cap = SavageHutterCap {
        slope_deg: 35.0,
        delta_deg: if radial { 0.0 } else { 25.0 },
        h0: 1.0,
        l0: if radial { 10.0 } else { 20.0 },
        xi0: 0.0,
        radial,
    };
    let t = 4.0;
    let (sc, xis, ys) = cap.scene_until(c.dx, c.order, t);
    let (out, wall) = timed(c, &sc, &c.opts())?;
    fill_run(row, &sc, &out, wall);
    Ok(cap.compare(
        &xis,
        &ys,
        &out.final_depth,
        &out.final_speed,
        t,
        FRONT_DEPTH_M,
    ))
}

/// [`Case::SlidingBlock`]: plug speed and runout.
fn run_sliding_block(c: &Config, row: &mut SuiteRow) -> Result<(), SuiteError> {
    let b = SlidingBlock::standard();
    let sc = b.scene(c.dx, c.order).map_err(|e| SuiteError::Case {
        case: c.label(),
        msg: e.0,
    })?;
    let opts = RunOptions {
        snapshot_times_s: vec![b.t_plug],
        ..c.opts()
    };
    let (out, wall) = timed(c, &sc, &opts)?;
    fill_run(row, &sc, &out, wall);
    let r = b.evaluate(&sc, &out).ok_or_else(|| SuiteError::Case {
        case: c.label(),
        msg: "no snapshot at the plug time".into(),
    })?;
    row.front_error_m = Some(r.travel - r.reach);
    row.speed_rel_error = Some((r.speed - r.speed_exact) / r.speed_exact);
    Ok(())
}

/// [`Case::LakeAtRest`]: final against initial depth.
fn run_lake_at_rest(c: &Config, row: &mut SuiteRow) -> Result<(), SuiteError> {
    let (nx, ny) = (
        (60.0 / c.dx).round() as usize,
        (34.0 / c.dx).round() as usize,
    );
    let sc = lake_scene(nx, ny, c.dx, 0.2, c.order, true);
    let (out, wall) = timed(c, &sc, &c.opts())?;
    fill_run(row, &sc, &out, wall);
    let e = errors(&out.final_depth, &sc.release_depth);
    set_h(row, e);
    Ok(())
}

/// [`Case::UniformFlow`]: speed at the probe against the uniform speed.
fn run_uniform_flow(c: &Config, row: &mut SuiteRow) -> Result<(), SuiteError> {
    let uf = UniformFlow::standard();
    let (sc, xis) = uf.scene(c.dx, c.order);
    let (out, wall) = timed(c, &sc, &c.opts())?;
    fill_run(row, &sc, &out, wall);
    let (_, u) = uf.at_probe(&out.final_depth, &out.final_speed, xis.len());
    let ue = uf.exact_speed();
    row.speed_rel_error = Some((u - ue) / ue);
    Ok(())
}

fn set_h(row: &mut SuiteRow, e: super::Errors) {
    row.h_rel_l1 = Some(e.rel_l1);
    row.h_rel_l2 = Some(e.rel_l2);
    row.h_rel_linf = Some(e.rel_linf);
}

fn fill_run(row: &mut SuiteRow, sc: &Scene, out: &Outcome, wall: f64) {
    row.wall_time_s = wall;
    row.cells = sc.dem.geom.len();
    row.steps = out.steps;
    row.mass_error = out.budget.rel_error();
    row.max_speed_m_s = out.max_speed_m_s;
}

/// Runs the whole suite (`quick`: two coarse resolutions per case); `progress` is called with
/// each configuration's label once it has run.
pub fn run_suite(
    quick: bool,
    precisions: &[Precision],
    progress: &mut dyn FnMut(&str),
) -> Result<Vec<SuiteRow>, SuiteError> {
    let mut rows = vec![];
    for c in configs(quick, precisions) {
        rows.push(run_config(&c)?);
        progress(&c.label());
    }
    Ok(rows)
}

/// An accuracy-per-time target: relative L2 error of h below `max_error` in under `max_wall_s`.
#[derive(Clone, Copy, Debug)]
pub struct Target {
    pub name: &'static str,
    pub case: Case,
    pub max_error: f64,
    pub max_wall_s: f64,
}

pub const TARGETS: [Target; 2] = [
    Target {
        name: "dam break, rel. L2 error of h at t = 5 s",
        case: Case::DamBreak,
        max_error: 0.02,
        max_wall_s: 1.0,
    },
    Target {
        name: "Savage-Hutter cap (1-D), rel. L2 error of h at t = 4 s",
        case: Case::Cap1d,
        max_error: 0.01,
        max_wall_s: 1.0,
    },
];

/// A target and the configuration that meets it fastest, or (when none does) the closest one:
/// the least max(error / bound, wall / bound).
#[derive(Clone, Debug)]
pub struct TargetResult {
    pub target: Target,
    pub pass: bool,
    /// (resolution, order, error, wall time); None when the case did not run.
    pub best: Option<(f64, &'static str, f64, f64)>,
}

impl TargetResult {
    pub fn line(&self) -> String {
        let t = &self.target;
        let verdict = if self.pass { "PASS" } else { "MISS" };
        match self.best {
            Some((dx, order, e, w)) => format!(
                "{verdict}  {} < {} in < {} s: {} dx = {dx} m, {order} order: error {e:.4} in {w:.3} s",
                t.name,
                t.max_error,
                t.max_wall_s,
                if self.pass {
                    "fastest meeting it"
                } else {
                    "closest"
                },
            ),
            None => format!("{verdict}  {}: not run", t.name),
        }
    }
}

/// Evaluates [`TARGETS`] on the rows in f64 (granava's precision).
pub fn targets(rows: &[SuiteRow]) -> Vec<TargetResult> {
    TARGETS
        .iter()
        .map(|t| {
            let cands: Vec<(f64, &'static str, f64, f64)> = rows
                .iter()
                .filter(|r| r.case == t.case.name() && is_f64(r))
                .filter_map(|r| {
                    r.h_rel_l2
                        .map(|e| (r.resolution_m, r.order, e, r.wall_time_s))
                })
                .collect();
            let meets = |c: &&(f64, &str, f64, f64)| c.2 < t.max_error && c.3 < t.max_wall_s;
            let fastest = cands
                .iter()
                .filter(meets)
                .min_by(|a, b| a.3.total_cmp(&b.3))
                .copied();
            let score = |c: &(f64, &str, f64, f64)| (c.2 / t.max_error).max(c.3 / t.max_wall_s);
            let closest = cands
                .iter()
                .min_by(|a, b| score(a).total_cmp(&score(b)))
                .copied();
            TargetResult {
                target: *t,
                pass: fastest.is_some(),
                best: fastest.or(closest),
            }
        })
        .collect()
}

fn is_f64(r: &SuiteRow) -> bool {
    r.precision == Precision::F64.name()
}

/// Issue #10's rule for keeping an f32 state: every case's error within this fraction of f64's.
pub const F32_RULE: f64 = 0.01;

/// An error measure of a row, where its case has it.
type Measure = fn(&SuiteRow) -> Option<f64>;

/// Where a change is: dx (m), order, e_f64, e_f32.
type At = (f64, &'static str, f64, f64);

/// The error measures the f32-state study sets against f64, per case: what `best_per_case`
/// reports, the other field's L2 error, the mass residual (round-off in f64 on every case), and
/// the lake's largest speed (its exact value is 0).
const MEASURES: [(&str, Measure); 6] = [
    ("rel. L2 of h", |r| r.h_rel_l2),
    ("rel. L2 of hu", |r| r.hu_rel_l2),
    ("speed rel. error", |r| r.speed_rel_error),
    ("front/runout error (m)", |r| r.front_error_m),
    ("mass residual", |r| Some(r.mass_error)),
    ("max speed (m/s), exact 0", |r| {
        (r.case == Case::LakeAtRest.name()).then_some(r.max_speed_m_s)
    }),
];

/// One error measure of one case in the f32-state study against f64.
#[derive(Clone, Debug)]
pub struct PrecisionCheck {
    pub case: &'static str,
    pub measure: &'static str,
    /// Configurations run in both precisions.
    pub pairs: usize,
    /// The largest |e_f32 − e_f64| / |e_f64| over them (∞ where f64's is 0 and f32's is not).
    pub worst_change: f64,
    /// Where it is.
    pub worst_at: At,
}

impl PrecisionCheck {
    pub fn pass(&self) -> bool {
        self.worst_change <= F32_RULE
    }

    pub fn line(&self) -> String {
        let (dx, order, e64, e32) = self.worst_at;
        format!(
            "{}  f32 state, {} {}: worst change {:.2e} of f64's (rule: {}), at dx = {dx} m, {order} order: {e64:.3e} in f64, {e32:.3e} in f32",
            if self.pass() { "PASS" } else { "MISS" },
            self.case,
            self.measure,
            self.worst_change,
            F32_RULE
        )
    }
}

/// The f32-state rows set against their f64 twins (same case, cell size and order), per case
/// and measure; empty when the suite ran in one precision only.
pub fn precision_checks(rows: &[SuiteRow]) -> Vec<PrecisionCheck> {
    let f32 = Precision::F32.name();
    let mut out = vec![];
    for case in Case::ALL {
        let pairs: Vec<(&SuiteRow, &SuiteRow)> = rows
            .iter()
            .filter(|r| r.case == case.name() && r.precision == f32)
            .filter_map(|r32| {
                rows.iter()
                    .find(|r| {
                        is_f64(r)
                            && r.case == r32.case
                            && r.order == r32.order
                            && r.resolution_m == r32.resolution_m
                    })
                    .map(|r64| (r64, r32))
            })
            .collect();
        for (measure, f) in MEASURES {
            let mut worst: Option<(f64, At)> = None;
            let mut n = 0;
            for (r64, r32) in &pairs {
                let (Some(e64), Some(e32)) = (f(r64), f(r32)) else {
                    continue;
                };
                n += 1;
                let change = if e32 == e64 {
                    0.0
                } else {
                    (e32 - e64).abs() / e64.abs()
                };
                let change = if change.is_nan() {
                    f64::INFINITY
                } else {
                    change
                };
                if worst.is_none_or(|(w, _)| change > w) {
                    worst = Some((change, (r64.resolution_m, r64.order, e64, e32)));
                }
            }
            if let Some((worst_change, worst_at)) = worst {
                out.push(PrecisionCheck {
                    case: case.name(),
                    measure,
                    pairs: n,
                    worst_change,
                    worst_at,
                });
            }
        }
    }
    out
}

/// Indices of the points not dominated in (wall time, error): no other point is at least as
/// fast and at least as accurate, and better in one. Sorted by wall time.
pub fn pareto(points: &[(f64, f64)]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..points.len())
        .filter(|&i| {
            let (w, e) = points[i];
            w.is_finite()
                && e.is_finite()
                && !points
                    .iter()
                    .enumerate()
                    .any(|(j, &(w2, e2))| j != i && w2 <= w && e2 <= e && (w2 < w || e2 < e))
        })
        .collect();
    idx.sort_by(|a, b| points[*a].0.total_cmp(&points[*b].0));
    idx
}

/// The cases charted: those with a relative error of h that is not round-off.
const CHARTED: [Case; 3] = [Case::DamBreak, Case::Cap1d, Case::Cap2d];

/// Writes `verify.csv`, `speed_accuracy.png` and `verify.md` into `dir` (created), each
/// atomically; returns the targets' results.
pub fn write_outputs(
    rows: &[SuiteRow],
    dir: &Path,
    quick: bool,
) -> Result<Vec<TargetResult>, SuiteError> {
    io::write_rows_csv_atomic(&dir.join("verify.csv"), rows)?;
    write_chart(rows, &dir.join("speed_accuracy.png"))?;
    let res = targets(rows);
    io::write_bytes_atomic(
        &dir.join("verify.md"),
        summary_md(rows, &res, quick).as_bytes(),
    )?;
    Ok(res)
}

fn write_chart(rows: &[SuiteRow], path: &Path) -> Result<(), SuiteError> {
    let mut series: Vec<(String, Vec<f64>, Vec<f64>)> = vec![];
    let (mut px, mut py) = (vec![], vec![]);
    for case in CHARTED {
        let mut pts = vec![];
        for order in [Order::First, Order::Second] {
            let sel: Vec<&SuiteRow> = rows
                .iter()
                .filter(|r| r.case == case.name() && r.order == order_name(order) && is_f64(r))
                .filter(|r| r.h_rel_l2.is_some())
                .collect();
            if sel.is_empty() {
                continue;
            }
            let x: Vec<f64> = sel.iter().map(|r| r.wall_time_s).collect();
            let y: Vec<f64> = sel.iter().filter_map(|r| r.h_rel_l2).collect();
            pts.extend(x.iter().copied().zip(y.iter().copied()));
            series.push((
                format!("{}, {} order", case.name(), order_name(order)),
                x,
                y,
            ));
        }
        // The per-case front as markers only: a NaN after each point breaks every line, so
        // the marks sit on the case's own curves without hiding their colours.
        for i in pareto(&pts) {
            px.extend([pts[i].0, f64::NAN]);
            py.extend([pts[i].1, f64::NAN]);
        }
    }
    // The f32-state study's runs as marks only, each on (or beside) its f64 twin's curve.
    let (mut fx, mut fy) = (vec![], vec![]);
    for r in rows.iter().filter(|r| !is_f64(r)) {
        if let (true, Some(e)) = (CHARTED.iter().any(|c| c.name() == r.case), r.h_rel_l2) {
            fx.extend([r.wall_time_s, f64::NAN]);
            fy.extend([e, f64::NAN]);
        }
    }
    let mut curves: Vec<Curve> = series
        .iter()
        .map(|(l, x, y)| Curve { label: l, x, y })
        .collect();
    curves.push(Curve {
        label: "Pareto-optimal (per case)",
        x: &px,
        y: &py,
    });
    if !fx.is_empty() {
        curves.push(Curve {
            label: "f32 state (study; every case and order)",
            x: &fx,
            y: &fy,
        });
    }
    let spec = plot::XySpec {
        title: "granava verify: accuracy against wall time",
        x_label: "wall time of the run (s)",
        y_label: "relative L2 error of h",
        log_x: true,
        log_y: true,
        curves: &curves,
    };
    plot::xy_png(path, &spec)?;
    Ok(())
}

/// `verify.md`: the targets, the best error per case, what each column means, all runs.
fn summary_md(rows: &[SuiteRow], res: &[TargetResult], quick: bool) -> String {
    let mut s = String::new();
    summary_head(&mut s, rows, res, quick);
    best_per_case(&mut s, rows);
    f32_against_f64(&mut s, rows);
    column_docs(&mut s);
    all_runs(&mut s, rows);
    s
}

// Writing to a String cannot fail, hence `let _ =` on each line of the sections below.

/// Title, suite size and solver time, the targets.
fn summary_head(s: &mut String, rows: &[SuiteRow], res: &[TargetResult], quick: bool) {
    let total: f64 = rows.iter().map(|r| r.wall_time_s).sum();
    let _ = writeln!(s, "# granava verify\n");
    let study = rows.iter().any(|r| !is_f64(r));
    let _ = writeln!(
        s,
        "{} suite, {} runs, {:.1} s of solver time on {} threads; {}. Results in `verify.csv`, chart in `speed_accuracy.png`.\n",
        if quick { "Quick" } else { "Full" },
        rows.len(),
        total,
        rayon::current_num_threads(),
        if study {
            "each configuration in f64 and again in the f32-state study (section \"f32 state against f64\"); the targets and the best errors are f64's"
        } else {
            "precision f64 (granava's)"
        }
    );
    let _ = writeln!(s, "## Targets\n");
    for r in res {
        let _ = writeln!(s, "- {}", r.line());
    }
    if quick {
        let _ = writeln!(
            s,
            "\n(Quick suite: coarse resolutions only; run `granava verify` without `--quick` to check the targets.)"
        );
    }
}

/// The best and the cheapest run of each case by its error measure.
fn best_per_case(s: &mut String, rows: &[SuiteRow]) {
    let _ = writeln!(s, "\n## Best error per case\n");
    let _ = writeln!(
        s,
        "| case | measure (abs.) | best | at dx (m), order | wall (s) | cheapest run: error (dx, order) | wall (s) |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for case in Case::ALL {
        let (measure, f): (&str, fn(&SuiteRow) -> Option<f64>) = match case {
            Case::DamBreak | Case::Cap1d | Case::Cap2d | Case::LakeAtRest => {
                ("rel. L2 of h", |r| r.h_rel_l2)
            }
            Case::SlidingBlock => ("plug speed rel. error", |r| r.speed_rel_error),
            Case::UniformFlow => ("speed rel. error", |r| r.speed_rel_error),
        };
        let sel: Vec<(&SuiteRow, f64)> = rows
            .iter()
            .filter(|r| r.case == case.name() && is_f64(r))
            .filter_map(|r| f(r).map(|e| (r, e.abs())))
            .collect();
        let best = sel.iter().min_by(|a, b| a.1.total_cmp(&b.1));
        let cheap = sel
            .iter()
            .min_by(|a, b| a.0.wall_time_s.total_cmp(&b.0.wall_time_s));
        if let (Some((b, be)), Some((c, ce))) = (best, cheap) {
            let _ = writeln!(
                s,
                "| {} | {measure} | {be:.3e} | {}, {} | {:.4} | {ce:.3e} ({}, {}) | {:.4} |",
                case.name(),
                b.resolution_m,
                b.order,
                b.wall_time_s,
                c.resolution_m,
                c.order,
                c.wall_time_s
            );
        }
    }
}

/// The f32-state study against f64, when it ran: per case and error measure, the largest
/// relative change, against issue #10's rule.
fn f32_against_f64(s: &mut String, rows: &[SuiteRow]) {
    let checks = precision_checks(rows);
    if checks.is_empty() {
        return;
    }
    let _ = writeln!(s, "\n## f32 state against f64\n");
    let _ = writeln!(
        s,
        "The f32-state study holds H, qx and qy in f32 (every stored value rounded to the nearest f32) and computes in f64: no f32 solver holds its state closer to f64's, so these are the least errors an f32 state costs. Issue #10 keeps an f32 state only if its error is within {} % of f64's on every case. Per case and measure, over the configurations run in both precisions: the largest |e_f32 − e_f64| / |e_f64|, and where it is.\n",
        F32_RULE * 100.0
    );
    let _ = writeln!(
        s,
        "| case | measure | configurations | worst change | at dx (m), order | f64 | f32 | within {} % |",
        F32_RULE * 100.0
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for c in &checks {
        let (dx, order, e64, e32) = c.worst_at;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.2e} | {dx}, {order} | {e64:.3e} | {e32:.3e} | {} |",
            c.case,
            c.measure,
            c.pairs,
            c.worst_change,
            if c.pass() { "yes" } else { "no" }
        );
    }
    let missed: Vec<&PrecisionCheck> = checks.iter().filter(|c| !c.pass()).collect();
    let _ = writeln!(
        s,
        "\n{}",
        if missed.is_empty() {
            "Every measure of every case is within the rule.".to_string()
        } else {
            format!(
                "{} of {} measures miss the rule, in the cases {}: an f32 state is not kept.",
                missed.len(),
                checks.len(),
                distinct(missed.iter().map(|c| c.case))
            )
        }
    );
}

/// The distinct names of `it`, in their first order, joined by commas.
fn distinct<'a>(it: impl Iterator<Item = &'a str>) -> String {
    let mut v: Vec<&str> = vec![];
    for x in it {
        if !v.contains(&x) {
            v.push(x);
        }
    }
    v.join(", ")
}

/// What the columns mean, in general and per case.
fn column_docs(s: &mut String) {
    let _ = writeln!(s, "\n## What each case's columns mean\n");
    let _ = writeln!(
        s,
        "Every row: `resolution_m` is the cell size (along the slope on the inclines, horizontal on the DEM cases), `wall_time_s` the solver run alone (scene building and comparison excluded), `mass_error` the relative residual of the volume budget, `max_speed_m_s` the largest speed of the run. Empty cells: the case has no such quantity. Errors are relative: ‖num − exact‖ / ‖exact‖ in L1, L2 and L∞ over the cells compared; hu is slope-normal depth × slope-parallel speed.\n"
    );
    for (c, d) in CASE_DOCS {
        let _ = writeln!(s, "- `{}`: {d}", c.name());
    }
    let _ = writeln!(
        s,
        "\nChart: relative L2 error of h against wall time, log–log, one curve per case and order (dam break and caps); the \"Pareto-optimal (per case)\" marks sit on each case's configurations that no other configuration of the same case beats in both wall time and error (f64 runs); with `--precision f32`, \"f32 state\" marks each f32-state run of those cases.\n"
    );
}

/// The table of every run.
fn all_runs(s: &mut String, rows: &[SuiteRow]) {
    let _ = writeln!(s, "## All runs\n");
    let _ = writeln!(
        s,
        "| case | dx (m) | order | precision | wall (s) | cells | steps | h L1 | h L2 | h L∞ | hu L1 | hu L2 | hu L∞ | front (m) | mass | speed | max speed (m/s) |"
    );
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.3} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1e} | {} | {:.3e} |",
            r.case,
            r.resolution_m,
            r.order,
            r.precision,
            r.wall_time_s,
            r.cells,
            r.steps,
            sci_or_empty(r.h_rel_l1, 3),
            sci_or_empty(r.h_rel_l2, 3),
            sci_or_empty(r.h_rel_linf, 3),
            sci_or_empty(r.hu_rel_l1, 3),
            sci_or_empty(r.hu_rel_l2, 3),
            sci_or_empty(r.hu_rel_linf, 3),
            r.front_error_m
                .map_or(String::new(), |x| format!("{x:+.2}")),
            r.mass_error,
            sci_or_empty(r.speed_rel_error, 3),
            r.max_speed_m_s
        );
    }
}

/// Each case's set-up and the meaning of its columns, for `verify.md`.
const CASE_DOCS: [(Case, &str); 6] = [
    (
        Case::DamBreak,
        "Mangeney et al. (2000): 35° incline, Coulomb δ = 25°, h0 = 1 m, 4 rows, t = 5 s. h and hu against the exact solution (u = m t behind the rarefaction, (2/3)(ξ/t + c0 + m t) in the fan) over the disturbed window [rarefaction tail − 5 m, front + 5 m]. `front_error_m`: numerical − exact position of the 5 cm contour (negative: the front lags).",
    ),
    (
        Case::Cap1d,
        "Savage–Hutter parabolic cap, uniform across (3 rows): 35°, δ = 25°, h0 = 1 m, L0 = 20 m, t = 4 s. h and hu (u = u_c + ξ̂ L′) over the whole grid; `front_error_m` as for the dam break, at the leading edge.",
    ),
    (
        Case::Cap2d,
        "Radial cap: 35°, δ = 0 (the only friction with a 2-D similarity solution), h0 = 1 m, L0 = 10 m, t = 4 s; hu against h·|u|, u = u_c e_ξ + r⃗ L′/L; front along the centre row.",
    ),
    (
        Case::SlidingBlock,
        "A 1-D cap (1 m × 20 m) on a 30° plane running out onto flat ground over a 30 m-radius transition, Coulomb μ = tan 20°, until at rest. No exact depth or velocity field: `speed_rel_error` is the mass-weighted mean speed at t = 4 s (whole mass on the plane) against the plug's a·t, a = g(sinθ − μ cosθ); `front_error_m` is the runout error: horizontal travel of the centre of mass minus the energy line's Δz/μ (negative: short; the mass's spreading and dissipation in the transition make it a model property, not a discretisation error, ≈ −11.5 m).",
    ),
    (
        Case::LakeAtRest,
        "Frictionless lake at rest, 60 m × 34 m, on the plane z = x′/32 + y′/64 oblique to the grid, with a shore, 20 s: the scheme's discrete equilibrium. h errors: final against initial depth (exact: unchanged); `max_speed_m_s` is the error measure (exact: 0); no hu error (the exact hu is 0) and no front. Not charted (round-off).",
    ),
    (
        Case::UniformFlow,
        "Uniform dry granular flow (docs/MODEL.md §6 defaults, flocculation, erosion and deposition off): a 2000 m strip of 2.5 m on a 30° plane, from rest, one row, t = 80 s. `speed_rel_error` is the speed at 60 % of the strip's mass counted from the rear (still uniform there) against `GranularLaw::uniform_speed` (30.5 m/s); the transient from rest has decayed to about 5e-6 by then, the floor of this column. No h, hu or front columns. Not charted (its error is not an error of h).",
    ),
];
