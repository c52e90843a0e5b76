//! The writers of one run's results: rasters, the time series CSV, pictures and
//! `summary.json`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;

use super::progress;
use crate::VERSION_LINE;
use crate::config::{self, InputDigest, SceneFile};
use crate::io::{self, FileEntry, Prepared, outdir};
use crate::measure;
use crate::plot::{self, MapLayer, MapSpec, Overlay, Series};
use crate::scene::Scene;
use crate::solver::{self, Outcome, RunOptions, SeriesRow, StopReason};
use crate::terrain::Raster;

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
    /// The 99.9th percentile of the peak speed (m/s) over the cells the flow reached (peak depth
    /// above `output.front_depth_m`; `measure::quantile`'s rule); null when none was reached.
    /// A few cells on cliffs, where the equations do not hold, can make the maximum
    /// (docs/MODEL.md, "Cliffs").
    pub p99_9_speed_m_s: Option<f64>,
    /// Where `max_speed_m_s` is: column and row as the rasters are written (row 0 at the
    /// north), the map x, y of the cell's centre and the bed slope there (degrees).
    pub max_speed_cell: Option<measure::CellAt>,
    /// The largest peak pressure (kPa), its 99.9th percentile over the reached cells, and where
    /// the largest is (as `max_speed_cell`).
    pub max_pressure_kpa: f64,
    pub p99_9_pressure_kpa: Option<f64>,
    pub max_pressure_cell: Option<measure::CellAt>,
    pub max_depth_m: f64,
    pub final_volume_m3: f64,
    pub released_volume_m3: f64,
    /// Released from `[secondary_release]` areas the flow reached (m³).
    pub secondary_released_volume_m3: f64,
    pub inflow_volume_m3: f64,
    pub eroded_volume_m3: f64,
    pub deposited_volume_m3: f64,
    /// Volume that left the terrain (m³): across the DEM's edge plus into NODATA cells.
    pub outflow_volume_m3: f64,
    pub outflow_edge_volume_m3: f64,
    pub outflow_nodata_volume_m3: f64,
    /// `outflow_volume_m3` over everything set moving (released, secondary, inflow, eroded);
    /// above 0.01 the run warns (`warnings`).
    pub outflow_fraction: f64,
    pub mass_balance_rel_error: f64,
    /// Residual of the number-density budget (Eq. 25), relative; 0 without snowballs.
    pub number_balance_rel_error: f64,
    /// Largest snowball fraction c1 of any cell, and when (s).
    pub max_c1: f64,
    pub max_c1_time_s: f64,
    /// Largest mass-weighted mean c1 of the moving snow, and when (s).
    pub max_mean_c1: f64,
    pub max_mean_c1_time_s: f64,
    pub stop_reason: StopReason,
    /// Volume (m³) still moving at the end (cells faster than `stop_speed_m_s`), and its
    /// fraction of the volume in the domain.
    pub moving_volume_m3: f64,
    pub moving_fraction: f64,
    /// The speed (m/s) above which a cell counted as moving.
    pub stop_speed_m_s: f64,
    pub runout_m: Option<f64>,
    pub runout_angle_deg: Option<f64>,
    pub affected_area_m2: f64,
    pub pressure_threshold_kpa: f64,
    /// Volume the `[[dam]]` walls added to the DEM (m³); 0 without dams.
    pub dam_volume_m3: f64,
    /// Area of the `[[resistance]]` (forest) cells (m²); 0 without forest.
    pub resistance_area_m2: f64,
    pub threads: usize,
    /// With `law = "samosat"`: the calibration the run used (`variant`: standard, small or
    /// medium), whether `variant = "auto"` chose it, and the release volume (m³) it went by.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samosat: Option<crate::physics::samosat_params::SamosatChoice>,
    /// Each secondary release area: name, volume (m³), trigger time (s; null if never reached).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub secondary_releases: Vec<solver::SecondaryOutcome>,
    /// With `--profile`: seconds per part of the solver's loop.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub profile: Option<solver::Profile>,
    /// What the scene was accepted with but probably not meant (also shown on stderr).
    pub warnings: Vec<String>,
    /// Every other file of the run in the folder, with its size and BLAKE3: `summary.json`
    /// is written last, so its presence means these are complete.
    pub files: Vec<FileEntry>,
}

/// How [`run_and_write`] runs and writes.
pub struct WriteOptions<'a> {
    /// Time each part of the solver's loop (`--profile`).
    pub profile: bool,
    pub quiet: bool,
    /// Take over a folder granava cannot tell is a run's (`--force`).
    pub force: bool,
    /// The contents of the scene's input files, for `scene.resolved.toml`.
    pub inputs: &'a [InputDigest],
    pub warnings: &'a [String],
    /// The scene file: with `inputs`, what the run must not write over in `out`.
    pub scene_file: &'a Path,
}

impl Summary {
    /// The stop reason as `granava run` prints it.
    pub(super) fn stop_reason_text(&self) -> &'static str {
        match self.stop_reason {
            StopReason::AtRest => "stopped (at rest: moving volume below threshold)",
            StopReason::KineticEnergy => "stopped (kinetic energy below threshold)",
            StopReason::Deposited => "stopped (everything at rest)",
            StopReason::TEnd => "reached t_end",
            StopReason::Time => "stopped at numerics.stop_time_s",
            StopReason::LeftDomain => "all material left the domain",
            StopReason::MaxSteps => {
                "STOPPED EARLY at numerics.max_steps (the results are those of an unfinished run)"
            }
        }
    }
}

/// Runs a resolved scene and writes every result into `out`, after removing an earlier run's
/// files there ([`outdir::prepare`]). `summary.json` is written last and lists every other
/// file, so its presence means the directory is complete.
pub fn run_and_write(
    sf: &SceneFile,
    scene: &Scene,
    out: &Path,
    w: &WriteOptions,
) -> Result<Summary> {
    run_and_write_outcome(sf, scene, out, w).map(|(s, _)| s)
}

/// [`run_and_write`], also returning the solver's outcome (the fields themselves), for a
/// caller that keeps them in memory (the Python package).
pub fn run_and_write_outcome(
    sf: &SceneFile,
    scene: &Scene,
    out: &Path,
    w: &WriteOptions,
) -> Result<(Summary, Outcome)> {
    let (prep, summary_path) = prepare_out(sf, out, w)?;
    let (outcome, mut summary) = simulate(sf, scene, w.profile, w.quiet, w.warnings)?;
    super::warn_all(&summary.warnings[w.warnings.len()..]);
    // The maps (hillshade, contours, PNG encoding), and the rasters, tables and the time-series
    // chart, are files of their own: written side by side on two cores, the maps (the
    // larger share) on their own.
    let title = sf.name.as_deref().unwrap_or("granava run");
    let (tables, pictures) = rayon::join(
        || -> Result<()> {
            write_rasters(sf, scene, &outcome, out)?;
            write_outline(scene, &outcome, out, sf.output.pressure_threshold_kpa)?;
            io::write_rows_csv_atomic(&out.join("timeseries.csv"), &outcome.series)?;
            write_timeseries_chart(scene, &outcome, out, title)
        },
        || write_maps(scene, &outcome, out, summary.pressure_threshold_kpa, title),
    );
    tables?;
    pictures?;
    summary.files = prep.produced()?;
    let json = serde_json::to_string_pretty(&summary).context("serialising the summary")?;
    io::write_bytes_atomic(&summary_path, json.as_bytes())?;
    Ok((summary, outcome))
}

/// Runs a resolved scene in memory, writing nothing: its outcome and the summary that
/// `summary.json` would hold (`files` empty). `warnings` (the scene's, from resolving it)
/// come first in the summary's, then the run's own (an unfinished run, outflow, late
/// snapshots), which the caller shows.
pub fn simulate(
    sf: &SceneFile,
    scene: &Scene,
    profile: bool,
    quiet: bool,
    warnings: &[String],
) -> Result<(Outcome, Summary)> {
    let opts = RunOptions {
        snapshot_times_s: sf.output.snapshots.clone(),
        profile,
        ..RunOptions::default()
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
    let mut summary = summarise(sf, scene, &outcome, wall);
    summary.warnings = warnings.to_vec();
    summary.warnings.extend(
        [
            outcome.unfinished_warning(&scene.numerics),
            outcome.budget.outflow_warning(),
            late_snapshots_warning(&sf.output.snapshots, &outcome),
        ]
        .into_iter()
        .flatten(),
    );
    Ok((outcome, summary))
}

/// Takes over `out` for a run (removing an earlier run's files: snapshots and rasters of
/// another format too) and writes `scene.resolved.toml` with the digests of the input files;
/// returns the prepared folder and the path of `summary.json`.
fn prepare_out(sf: &SceneFile, out: &Path, w: &WriteOptions) -> Result<(Prepared, PathBuf)> {
    let inputs = super::input_paths(&[w.scene_file], w.inputs);
    let prep = outdir::prepare(out, outdir::RUN, w.force, &[], &inputs)?;
    let resolved = format!(
        "# {VERSION_LINE}\n# resolved scene: every default filled in; re-run with `granava run {} --out DIR`\n{}{}",
        out.join("scene.resolved.toml").display(),
        config::digest_lines(w.inputs),
        sf.to_toml()
    );
    io::write_bytes_atomic(&out.join("scene.resolved.toml"), resolved.as_bytes())?;
    Ok((prep, out.join(outdir::RUN.marker)))
}

/// The peak, final and arrival rasters and the snapshots, NaN outside the DEM.
fn write_rasters(sf: &SceneFile, scene: &Scene, outcome: &Outcome, out: &Path) -> Result<()> {
    let fmt = sf.output.format;
    let g = &scene.dem.geom;
    let raster = |v: &Vec<f64>| Raster {
        geom: g.clone(),
        data: v.clone(),
    };
    let ext = fmt.extension();
    // Name, values, what the band holds and its unit (`1`: a fraction, on a fixed 0–1 ramp).
    let mut fields: Vec<(String, &Vec<f64>, String, &str)> = vec![
        field(
            "peak_depth_m",
            &outcome.peak_depth,
            "peak flow depth over the run",
            "m",
        ),
        field(
            "peak_speed_m_s",
            &outcome.peak_speed,
            "peak speed over the run",
            "m/s",
        ),
        field(
            "peak_pressure_kpa",
            &outcome.peak_pressure_kpa,
            "peak pressure over the run",
            "kPa",
        ),
        field(
            "deposit_depth_m",
            &outcome.final_depth,
            "depth at the end of the run (the deposit, once the snow is at rest)",
            "m",
        ),
        field(
            "arrival_time_s",
            &outcome.arrival_s,
            "time the flow first reached the cell",
            "s",
        ),
    ];
    if scene.flocculates() {
        fields.push(field(
            "peak_c1",
            &outcome.peak_c1,
            "peak snowball volume fraction c1",
            "1",
        ));
        fields.push(field(
            "final_c1",
            &outcome.final_c1,
            "snowball volume fraction c1 at the end of the run",
            "1",
        ));
    }
    if scene.erodes() {
        fields.push(field(
            "eroded_depth_m",
            &outcome.eroded_depth,
            "depth of snow cover eroded",
            "m",
        ));
    }
    for s in &outcome.snapshots {
        let t = crate::numfmt::shortest(s.t_s);
        for (name, v, what, unit) in [
            ("depth_m", &s.depth, "flow depth", "m"),
            ("speed_m_s", &s.speed, "speed", "m/s"),
        ] {
            let file = snapshot_file(s.t_s, name, ext);
            let stem = file.trim_end_matches(&format!(".{ext}")).to_string();
            fields.push((stem, v, format!("{what} at t = {t} s"), unit));
        }
    }
    for (name, v, description, unit) in fields {
        let mut r = raster(v);
        mask_outside(&mut r, &scene.dem);
        let band = io::Band {
            description,
            unit: unit.to_string(),
        };
        io::write_raster_band(&out.join(format!("{name}.{ext}")), &r, fmt, Some(&band))?;
        // Arrival at t = 0 (the release) is a time like any other: drawn, not transparent.
        let range = (unit == "1").then_some((0.0, 1.0));
        let qml = crate::plot::raster_qml(&r, unit, range, name != "arrival_time_s");
        io::write_bytes_atomic(&out.join(format!("{name}.qml")), qml.as_bytes())?;
    }
    Ok(())
}

/// One row of [`write_rasters`]' table.
fn field<'a>(
    name: &str,
    v: &'a Vec<f64>,
    description: &str,
    unit: &'a str,
) -> (String, &'a Vec<f64>, String, &'a str) {
    (name.to_string(), v, description.to_string(), unit)
}

/// The file name of field `name` of the snapshot at `t_s`: `snapshot_t00010.0s_depth_m.tif`,
/// with as many decimals as the time needs to be read back exactly (`snapshot_t00000.25s_…`),
/// so two requested times never share a name.
pub fn snapshot_file(t_s: f64, name: &str, ext: &str) -> String {
    let one = format!("{t_s:07.1}");
    let time = if one.parse::<f64>() == Ok(t_s) {
        one
    } else {
        // The shortest decimal that reads back as t_s, its whole part padded as above.
        let exact = format!("{t_s}");
        let (whole, frac) = exact.split_once('.').unwrap_or((&exact, "0"));
        format!("{whole:0>5}.{frac}")
    };
    format!("snapshot_t{time}s_{name}.{ext}")
}

/// The warning for the requested snapshot times a run ended before (`output.snapshots`), if
/// any: no file is written for them.
fn late_snapshots_warning(requested: &[f64], outcome: &Outcome) -> Option<String> {
    let late: Vec<String> = requested
        .iter()
        .filter(|t| !outcome.snapshots.iter().any(|s| s.t_s == **t))
        .map(|t| format!("{t} s"))
        .collect();
    (!late.is_empty()).then(|| {
        format!(
            "output.snapshots: the run ended at t = {:.1} s, before {}; no snapshot is written for {}. Ask for earlier times, or let the run go on (numerics.stop = \"t_end\" with numerics.t_end_s past them)",
            outcome.simulated_time_s,
            late.join(", "),
            if late.len() == 1 { "it" } else { "them" }
        )
    })
}

/// `affected.geojson`: the outline of the cells whose peak pressure exceeds `thr` (kPa), the
/// affected area and runout of `summary.json`, as cell-edge polygons in the DEM's CRS (QGIS
/// opens it over the rasters, styled by `affected.qml` as a line with no fill; a site can take
/// it as an observed outline).
fn write_outline(scene: &Scene, outcome: &Outcome, out: &Path, thr: f64) -> Result<()> {
    let mask = measure::affected_mask(outcome, thr);
    let g = &scene.dem.geom;
    let polys = crate::terrain::trace_mask(g, &mask);
    io::write_polygons_geojson(&out.join(AFFECTED_OUTLINE), &polys, g.crs_wkt.as_deref())?;
    let qml = crate::plot::outline_qml();
    io::write_bytes_atomic(&out.join(AFFECTED_STYLE), qml.as_bytes())?;
    Ok(())
}

/// The run's affected outline (peak pressure above `output.pressure_threshold_kpa`).
pub const AFFECTED_OUTLINE: &str = "affected.geojson";
/// Its QGIS style.
const AFFECTED_STYLE: &str = "affected.qml";

/// The summary of a run that took `wall` seconds.
fn summarise(sf: &SceneFile, scene: &Scene, outcome: &Outcome, wall: f64) -> Summary {
    let thr = sf.output.pressure_threshold_kpa;
    let mask = measure::affected_mask(outcome, thr);
    let runout = measure::runout_m(scene, &mask);
    let reached = measure::reached_mask(outcome, scene.front_depth_m);
    let speed = measure::extremes(&scene.dem, &outcome.peak_speed, &reached);
    let pressure = measure::extremes(&scene.dem, &outcome.peak_pressure_kpa, &reached);
    Summary {
        granava_version: VERSION_LINE.to_string(),
        scene: sf.name.clone().unwrap_or_default(),
        steps: outcome.steps,
        simulated_time_s: outcome.simulated_time_s,
        wall_time_s: wall,
        cell_updates_per_s: outcome.cell_updates as f64 / wall.max(1e-9),
        max_speed_m_s: outcome.max_speed_m_s,
        p99_9_speed_m_s: speed.high,
        max_speed_cell: speed.cell,
        max_pressure_kpa: pressure.max,
        p99_9_pressure_kpa: pressure.high,
        max_pressure_cell: pressure.cell,
        max_depth_m: outcome.max_depth_m,
        final_volume_m3: outcome.budget.flowing_m3 + outcome.budget.deposited_m3,
        released_volume_m3: outcome.budget.released_m3,
        secondary_released_volume_m3: outcome.budget.secondary_released_m3,
        inflow_volume_m3: outcome.budget.inflow_m3,
        eroded_volume_m3: outcome.budget.eroded_m3,
        deposited_volume_m3: outcome.budget.deposited_m3,
        outflow_volume_m3: outcome.budget.outflow_m3,
        outflow_edge_volume_m3: outcome.budget.outflow_edge_m3,
        outflow_nodata_volume_m3: outcome.budget.outflow_nodata_m3(),
        outflow_fraction: outcome.budget.outflow_fraction(),
        mass_balance_rel_error: outcome.budget.rel_error(),
        number_balance_rel_error: outcome.number_budget.rel_error(),
        max_c1: outcome.max_c1,
        max_c1_time_s: outcome.max_c1_time_s,
        max_mean_c1: outcome.max_mean_c1,
        max_mean_c1_time_s: outcome.max_mean_c1_time_s,
        stop_reason: outcome.stop_reason,
        moving_volume_m3: outcome.moving_volume_m3,
        moving_fraction: outcome.moving_fraction(),
        stop_speed_m_s: outcome.stop_speed_m_s,
        runout_m: runout,
        runout_angle_deg: runout.and_then(|r| measure::runout_angle_deg(scene, &mask, r)),
        affected_area_m2: measure::affected_area_m2(scene, &mask),
        pressure_threshold_kpa: thr,
        dam_volume_m3: scene.dams.iter().fold(0.0, |a, d| a + d.volume_m3),
        resistance_area_m2: scene.resistance.as_ref().map_or(0.0, |r| {
            r.coefficient.iter().filter(|c| **c > 0.0).count() as f64 * scene.dem.geom.cell_area()
        }),
        threads: rayon::current_num_threads(),
        samosat: match &scene.friction {
            crate::physics::Friction::Samosat(s) => s.choice,
            _ => None,
        },
        secondary_releases: outcome.secondary.clone(),
        profile: outcome.profile.clone(),
        warnings: Vec::new(),
        files: Vec::new(),
    }
}

/// Sets `r` to NaN where the DEM has no value.
fn mask_outside(r: &mut Raster<f64>, dem: &Raster<f64>) {
    for (v, z) in r.data.iter_mut().zip(&dem.data) {
        if !z.is_finite() {
            *v = f64::NAN;
        }
    }
}

/// The maps of a run (`map.png`, and `map_c1.png` with snowballs); `thr` (kPa) is the
/// affected-area threshold, drawn as the pressure contour.
fn write_maps(scene: &Scene, out: &Outcome, dir: &Path, thr: f64, title: &str) -> Result<()> {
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
    let dam_lines: Vec<_> = scene.dams.iter().map(|d| d.line.clone()).collect();
    let forest = scene
        .resistance
        .as_ref()
        .map_or(&[][..], |r| &r.outline[..]);
    let secondary: Vec<_> = scene.secondary.iter().map(|s| s.outline.clone()).collect();
    let mut overlays = vec![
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
    if !forest.is_empty() {
        overlays.push(Overlay {
            polygons: forest,
            lines: &[],
            points: &[],
            color: (0, 120, 40),
            label: "forest (resistance)",
        });
    }
    if !dam_lines.is_empty() {
        overlays.push(Overlay {
            polygons: &[],
            lines: &dam_lines,
            points: &[],
            color: (150, 60, 0),
            label: "dam",
        });
    }
    if !secondary.is_empty() {
        overlays.push(Overlay {
            polygons: &secondary,
            lines: &[],
            points: &[],
            color: (20, 140, 160),
            label: "secondary release",
        });
    }
    let spec = MapSpec {
        title: &format!("{title}: peak pressure"),
        dem: &scene.dem,
        layer: MapLayer {
            field: &field,
            label: "peak pressure (kPa)",
            log_scale: true,
            min_visible: thr.min(0.1),
        },
        overlays: &overlays,
        contours: &[thr],
        range: None,
    };
    plot::map_png(&dir.join("map.png"), &spec)?;
    if scene.flocculates() {
        let c1 = Raster {
            geom: g.clone(),
            data: out.peak_c1.clone(),
        };
        let spec = MapSpec {
            title: &format!("{title}: peak snowball fraction c1"),
            dem: &scene.dem,
            layer: MapLayer {
                field: &c1,
                label: "peak snowball fraction c1",
                log_scale: false,
                min_visible: 1e-4,
            },
            overlays: &overlays,
            contours: &[],
            range: None,
        };
        plot::map_png(&dir.join("map_c1.png"), &spec)?;
    }
    Ok(())
}

/// `timeseries.png`: speed, depth, moving volume, and with snowballs c1, and with a thalweg the
/// front's position.
fn write_timeseries_chart(scene: &Scene, out: &Outcome, dir: &Path, title: &str) -> Result<()> {
    let t: Vec<f64> = out.series.iter().map(|r| r.t_s).collect();
    let col = |f: fn(&SeriesRow) -> f64| out.series.iter().map(f).collect::<Vec<f64>>();
    let speed = col(|r| r.max_speed_m_s);
    let depth = col(|r| r.max_depth_m);
    // What the stop rule reads: the volume faster than the stop speed.
    let moving = col(|r| r.moving_volume_m3);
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
            values: &moving,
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
