//! `granava run`, `verify`, `resolution` and `observe`: each parses its arguments, runs, writes
//! and prints a summary.

use std::io::Write as _;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};

use super::write::{WriteOptions, run_and_write};
use super::{
    AffectedFieldArg, FormatArg, ObserveArgs, ResolutionArgs, RunArgs, VerifyArgs, progress,
    warn_all,
};
use crate::VERSION_LINE;
use crate::config;
use crate::io::outdir;
use crate::io::{self, RasterFormat};
use crate::measure;
use crate::plot;
use crate::resolution;
use crate::site;
use crate::solver::Precision;
use crate::verify::suite;

pub(super) fn cmd_run(a: RunArgs, quiet: bool, force: bool) -> Result<()> {
    let overrides = a
        .set
        .iter()
        .map(|s| config::parse_override(s).map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    let mut sf = config::read_scene_file(&a.scene, &overrides)?;
    if let Some(f) = a.format {
        sf.output.format = match f {
            FormatArg::Geotiff => RasterFormat::GeoTiff,
            FormatArg::Ascii => RasterFormat::Ascii,
        };
    }
    let scenarios = sf.release_scenarios(&a.scene)?;
    if scenarios.len() > 1 && sf.release.scenario.is_none() {
        return run_scenarios(&a, &sf, &scenarios, quiet, force);
    }
    let summary = run_one(&a, &sf, &a.out, quiet, force)?;
    // Printing must not panic when the reader has gone (e.g. `| head`).
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "{}: {} in {:.1} s simulated ({} steps, {:.2} s wall); runout {}; max speed {}; mass balance error {:.1e}",
        a.scene.display(),
        summary.stop_reason_text(),
        summary.simulated_time_s,
        summary.steps,
        summary.wall_time_s,
        summary
            .runout_m
            .map_or("n/a (no thalweg)".to_string(), |r| format!("{r:.0} m")),
        max_speed_text(
            summary.max_speed_m_s,
            summary.max_speed_cell.as_ref(),
            summary.p99_9_speed_m_s
        ),
        summary.mass_balance_rel_error
    );
    let _ = writeln!(so, "results in {}", a.out.display());
    let _ = writeln!(so, "  map: {}", a.out.join("map.png").display());
    Ok(())
}

/// The max speed as `granava run` prints it: with the 99.9th percentile over the reached cells,
/// and where the maximum is when it sits on a cliff (a bed steeper than
/// `measure::CLIFF_SLOPE_DEG`, where the depth-averaged equations do not hold).
fn max_speed_text(max: f64, cell: Option<&measure::CellAt>, p99_9: Option<f64>) -> String {
    let mut notes = Vec::new();
    if let Some(c) = cell.filter(|c| c.slope_deg > measure::CLIFF_SLOPE_DEG) {
        notes.push(format!(
            "at a {:.0}° cliff cell, column {} row {}",
            c.slope_deg, c.col, c.row
        ));
    }
    if let Some(p) = p99_9 {
        notes.push(format!("99.9th percentile {p:.1} m/s"));
    }
    if notes.is_empty() {
        format!("{max:.1} m/s")
    } else {
        format!("{max:.1} m/s ({})", notes.join("; "))
    }
}

/// Resolves `sf` (its warnings on stderr), runs it and writes its results into `out`.
fn run_one(
    a: &RunArgs,
    sf: &config::SceneFile,
    out: &std::path::Path,
    quiet: bool,
    force: bool,
) -> Result<super::Summary> {
    let (scene, warnings) = sf.resolve_with_warnings(&a.scene)?;
    warn_all(&warnings);
    let inputs = sf.input_digests()?;
    let opts = WriteOptions {
        profile: a.profile,
        quiet,
        force,
        inputs: &inputs,
        warnings: &warnings,
        scene_file: &a.scene,
    };
    // On a worker of the pool, so that the solver's parallel passes split their rows between
    // this thread and the others (from outside the pool each pass would be injected and this
    // thread would sleep until it completes).
    rayon::scope(|_| run_and_write(sf, &scene, out, &opts))
}

/// Runs each release scenario of `sf` into `OUT/<scenario>/` and writes `OUT/scenarios.csv`
/// (per scenario: released volume, runout, affected area, stop reason), as AvaFrame runs every
/// file of `REL/`.
fn run_scenarios(
    a: &RunArgs,
    sf: &config::SceneFile,
    scenarios: &[config::Scenario],
    quiet: bool,
    force: bool,
) -> Result<()> {
    let inputs = super::input_paths(&[&a.scene], &sf.input_digests()?);
    let out = outdir::prepare(&a.out, outdir::SCENARIOS, force, &[], &inputs)?;
    let mut rows = Vec::new();
    let mut so = std::io::stdout().lock();
    for sc in scenarios {
        let mut sfi = sf.clone();
        sfi.release.scenario = Some(sc.name.clone());
        let dir = a.out.join(&sc.folder);
        let s = run_one(a, &sfi, &dir, quiet, force)
            .with_context(|| format!("release scenario `{}`", sc.name))?;
        let _ = writeln!(
            so,
            "{}: {}: released {:.0} m³, {}; runout {}; results in {}",
            a.scene.display(),
            sc.name,
            s.released_volume_m3,
            s.stop_reason_text(),
            s.runout_m
                .map_or("n/a (no thalweg)".to_string(), |r| format!("{r:.0} m")),
            dir.display()
        );
        rows.push(ScenarioRow {
            scenario: sc.name.clone(),
            folder: sc.folder.clone(),
            released_volume_m3: s.released_volume_m3,
            secondary_released_volume_m3: s.secondary_released_volume_m3,
            runout_m: s.runout_m,
            affected_area_m2: s.affected_area_m2,
            max_speed_m_s: s.max_speed_m_s,
            stop_reason: s.stop_reason,
            mass_balance_rel_error: s.mass_balance_rel_error,
        });
    }
    io::write_rows_csv_atomic(&a.out.join("scenarios.csv"), &rows)?;
    out.write_manifest(VERSION_LINE)?;
    let _ = writeln!(
        so,
        "{} scenarios; index in {}",
        rows.len(),
        a.out.join("scenarios.csv").display()
    );
    Ok(())
}

/// The scene file, `extra` and the scene's input files (those it names, as far as it reads:
/// a scene that does not read fails later with its own message).
fn scene_inputs(
    scene: &std::path::Path,
    overrides: &[(String, toml::Value)],
    extra: &[&std::path::Path],
) -> Vec<std::path::PathBuf> {
    let digests = config::read_scene_file(scene, overrides)
        .ok()
        .and_then(|sf| sf.input_digests().ok())
        .unwrap_or_default();
    let mut files = vec![scene];
    files.extend_from_slice(extra);
    super::input_paths(&files, &digests)
}

/// A row of `scenarios.csv`.
#[derive(serde::Serialize)]
struct ScenarioRow {
    scenario: String,
    folder: String,
    released_volume_m3: f64,
    secondary_released_volume_m3: f64,
    runout_m: Option<f64>,
    affected_area_m2: f64,
    max_speed_m_s: f64,
    stop_reason: crate::solver::StopReason,
    mass_balance_rel_error: f64,
}

pub(super) fn cmd_verify(a: VerifyArgs, quiet: bool, force: bool) -> Result<()> {
    let out = outdir::prepare(&a.out, outdir::VERIFY, force, &[], &[])?;
    let precisions: &[Precision] = if a.f32_study {
        &[Precision::F64, Precision::F32]
    } else {
        &[Precision::F64]
    };
    let pb = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(suite::configs(a.quick, precisions).len() as u64)
    };
    pb.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let rows = suite::run_suite(a.quick, precisions, &mut |label| {
        pb.inc(1);
        pb.set_message(label.to_string());
    });
    pb.finish_and_clear();
    let rows = rows.context("running the verification suite")?;
    let res = suite::write_outputs(&rows, &a.out, a.quick)?;
    out.write_manifest(VERSION_LINE)?;
    let mut so = std::io::stdout().lock();
    for r in &res {
        let _ = writeln!(so, "{}", r.line());
    }
    for c in suite::precision_checks(&rows) {
        let _ = writeln!(so, "{}", c.line());
    }
    if a.quick {
        let _ = writeln!(
            so,
            "(quick suite: coarse resolutions only; run without --quick to check the targets)"
        );
    }
    let _ = writeln!(
        so,
        "{} runs; results in {} (verify.csv, speed_accuracy.png, verify.md)",
        rows.len(),
        a.out.display()
    );
    Ok(())
}

pub(super) fn cmd_resolution(a: ResolutionArgs, quiet: bool, force: bool) -> Result<()> {
    let mut overrides = a
        .set
        .iter()
        .map(|s| config::parse_override(s).map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    if let Some(t) = a.at_time_s {
        if !(t.is_finite() && t > 0.0) {
            bail!("--at-time-s must be a positive number of seconds, got {t}");
        }
        // The scene's own check refuses a time beyond its t_end_s, naming the key.
        overrides.push(("numerics.stop".into(), toml::Value::String("time".into())));
        overrides.push(("numerics.stop_time_s".into(), toml::Value::Float(t)));
    }
    let inputs = scene_inputs(&a.scene, &overrides, &[]);
    let out = outdir::prepare(&a.out, outdir::RESOLUTION, force, &[], &inputs)?;
    let pb = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(a.cells.len() as u64)
    };
    pb.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let rows = resolution::study(&a.scene, &overrides, &a.cells, &mut |c| {
        pb.set_message(format!("{c} m cells"));
        pb.inc(1);
    });
    pb.finish_and_clear();
    let rows = rows?;
    io::write_rows_csv_atomic(&a.out.join("resolution.csv"), &rows)?;
    let series = resolution::relative_to_finest(&rows);
    let curves: Vec<plot::Curve> = series
        .iter()
        .map(|(l, x, y)| plot::Curve { label: l, x, y })
        .collect();
    let name = a
        .scene
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let cells: Vec<String> = rows.iter().map(|r| format!("{}", r.cell_m)).collect();
    let spec = plot::XySpec {
        title: &format!(
            "{name}: outcome against cost at {} m cells",
            cells.join(", ")
        ),
        x_label: "wall time of one run (s)",
        y_label: "difference from the finest run (%)",
        log_x: true,
        log_y: false,
        curves: &curves,
    };
    plot::xy_png(&a.out.join("resolution.png"), &spec)?;
    out.write_manifest(VERSION_LINE)?;
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "cell (m)  wall (s)  at (s)  runout (m)  affected area (m²)  volume (m³)  deposited (m³)"
    );
    for r in &rows {
        let _ = writeln!(
            so,
            "{:8}  {:8.2}  {:6.0}  {:10}  {:18.0}  {:11.0}  {:14.0}",
            r.cell_m,
            r.wall_time_s,
            r.simulated_time_s,
            r.runout_m.map_or("n/a".into(), |v| format!("{v:.0}")),
            r.affected_area_m2,
            r.volume_m3,
            r.deposited_volume_m3
        );
    }
    let _ = writeln!(
        so,
        "results in {} (resolution.csv, resolution.png)",
        a.out.display()
    );
    Ok(())
}

pub(super) fn cmd_observe(a: ObserveArgs, quiet: bool, force: bool) -> Result<()> {
    let overrides = a
        .set
        .iter()
        .map(|s| config::parse_override(s).map_err(anyhow::Error::msg))
        .collect::<Result<Vec<_>>>()?;
    let raster: Vec<&std::path::Path> = a.from_raster.iter().map(|p| p.as_path()).collect();
    let inputs = scene_inputs(&a.scene, &overrides, &raster);
    let out = outdir::prepare(&a.out, outdir::OBSERVE, force, &[], &inputs)?;
    if let (Some(raster), Some(threshold)) = (&a.from_raster, a.threshold) {
        let field = match a.field {
            AffectedFieldArg::PeakPressureKpa => site::AffectedField::PeakPressureKpa,
            AffectedFieldArg::PeakDepthM => site::AffectedField::PeakDepthM,
            AffectedFieldArg::PeakSpeedMS => site::AffectedField::PeakSpeedMS,
        };
        let r = site::site_from_raster(&site::RasterSiteRequest {
            scene: &a.scene,
            out: &a.out,
            raster,
            threshold,
            field,
        })?;
        out.write_manifest(VERSION_LINE)?;
        let mut so = std::io::stdout().lock();
        let _ = writeln!(
            so,
            "{}: affected {} cells ({:.0} m²) where it exceeds {threshold}; runout {}",
            raster.display(),
            r.affected_cells,
            r.affected_area_m2,
            r.runout_m
                .map_or("n/a (no thalweg)".to_string(), |v| format!("{v:.0} m"))
        );
        let _ = writeln!(so, "site written: {}", r.site_path.display());
        return Ok(());
    }
    let req = site::TwinRequest {
        scene: &a.scene,
        out: &a.out,
        overrides: &overrides,
        seed: a.seed,
        outline_jitter_m: a.outline_jitter_m,
        volume_error: a.volume_error,
        runout_error_m: a.runout_error_m,
        front_times_s: &a.front_times,
        front_error_m: a.front_error_m,
        points: &a.points,
        speed_error_m_s: a.speed_error_m_s,
        arrival_error_s: a.arrival_error_s,
    };
    let mut prog = progress(quiet);
    let result = site::make_twin(&req, &mut prog);
    if let Some(pb) = &prog.0 {
        pb.finish_and_clear();
    }
    let r = result?;
    out.write_manifest(VERSION_LINE)?;
    let mut so = std::io::stdout().lock();
    let _ = writeln!(
        so,
        "{}: affected {} cells ({:.0} m²), deposit {} cells holding {:.4e} m³ (written as observed: {:.4e} m³); runout {}",
        a.scene.display(),
        r.affected_cells,
        r.affected_area_m2,
        r.deposit_cells,
        r.deposited_m3,
        r.observed_volume_m3,
        match (r.runout_m, r.observed_runout_m) {
            (Some(v), Some(o)) if o != v => format!("{v:.0} m (written as observed: {o:.1} m)"),
            (Some(v), _) => format!("{v:.0} m"),
            _ => "n/a (no thalweg)".to_string(),
        }
    );
    let _ = writeln!(so, "site written: {}", r.site_path.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_max_speed_names_a_cliff_and_gives_the_percentile() {
        let at = |slope_deg| measure::CellAt {
            col: 3,
            row: 7,
            x: 1.0,
            y: 2.0,
            slope_deg,
        };
        assert_eq!(
            max_speed_text(97.14, Some(&at(74.2)), Some(59.0)),
            "97.1 m/s (at a 74° cliff cell, column 3 row 7; 99.9th percentile 59.0 m/s)"
        );
        assert_eq!(
            max_speed_text(40.0, Some(&at(35.0)), Some(39.5)),
            "40.0 m/s (99.9th percentile 39.5 m/s)"
        );
        assert_eq!(max_speed_text(0.0, None, None), "0.0 m/s");
    }
}
