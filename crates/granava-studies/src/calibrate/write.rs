//! The outputs of a calibration, each file written once from the in-memory result:
//! calibration.resolved.toml, best.toml, report.md, objective.png, best_map.png and, after the
//! Bayesian stage, its files ([`super::bayes::report`]). The trace is written as the
//! simulations run ([`super::problem::Trace`]).

use std::path::Path;

use super::bayes;
use super::problem::{Calibration, Evaluation, Outcome, overrides_for};
use super::{CalibError, CalibResult};
use granava_core::numfmt;
use granava_core::terrain::Raster;
use granava_files::config;
use granava_files::io;
use granava_files::plot::{self, MapLayer, Overlay};

/// File names written into the output folder.
pub const TRACE_FILE: &str = "trace.csv";
pub const BEST_FILE: &str = "best.toml";
pub const REPORT_FILE: &str = "report.md";
pub const RESOLVED_FILE: &str = "calibration.resolved.toml";

/// `calibration.resolved.toml`: the calibration with every default filled in. Its text
/// identifies a calibration: `granava hazard` reuses a posterior only when the resolved
/// calibration beside it is this text.
pub fn resolved_toml(cal: &Calibration, version: &str) -> String {
    // The input files' contents are part of the identity: a posterior made on another DEM or
    // other observations under the same names is stale.
    format!(
        "# {version}\n# resolved calibration: every default filled in, paths absolute\n{}{}",
        config::digest_lines(&cal.inputs),
        cal.to_toml()
    )
}

/// `best.toml`: the best parameters as dotted `[overrides]` (the keys `--set` takes) and as a
/// scene table `[scene]` (to paste into a scene file).
pub fn best_toml(cal: &Calibration, best: &Evaluation, version: &str) -> String {
    let mut ov = toml::Table::new();
    let mut scene = toml::Table::new();
    for (p, v) in cal.params.iter().zip(&best.params) {
        ov.insert(p.name.clone(), toml::Value::Float(*v));
        let _ = config::set_dotted(&mut scene, &p.name, toml::Value::Float(*v));
    }
    let mut root = toml::Table::new();
    let mut info = toml::Table::new();
    info.insert("evaluation".into(), toml::Value::Integer(best.index as i64));
    info.insert("objective".into(), toml::Value::Float(best.objective));
    root.insert("best".into(), toml::Value::Table(info));
    root.insert("overrides".into(), toml::Value::Table(ov));
    root.insert("scene".into(), toml::Value::Table(scene));
    let set: Vec<String> = cal
        .params
        .iter()
        .zip(&best.params)
        .map(|(p, v)| format!("--set {}={v}", p.name))
        .collect();
    format!(
        "# {version}: best parameters of the calibration {}\n\
         # [overrides]: dotted scene names and values, what `--set KEY=VALUE` takes:\n\
         #   granava run {} --out DIR {}\n\
         # [scene]: the same values as scene tables, to paste into (merge with) a scene file.\n\
         # [best]: which evaluation of trace.csv this is and its objective.\n{}",
        cal.path.display(),
        cal.site.scene_path.display(),
        set.join(" "),
        toml::to_string_pretty(&root).unwrap_or_default()
    )
}

/// Writes every output of `res` into `out` (the trace is already there): resolved
/// calibration, best.toml, report.md, objective.png, best_map.png, then the Bayesian stage's
/// files.
pub fn write_outputs(
    cal: &Calibration,
    res: &CalibResult,
    out: &Path,
    version: &str,
) -> Result<(), CalibError> {
    let outcome = &res.outcome;
    io::write_bytes_atomic(
        &out.join(RESOLVED_FILE),
        resolved_toml(cal, version).as_bytes(),
    )?;
    let best = outcome.best_evaluation();
    if let Some(b) = best {
        let mut text = best_toml(cal, b, version);
        if let Some(r) = &res.bayes {
            text = format!(
                "{}{text}{}",
                bayes::report::best_toml_head(r),
                bayes::report::best_toml_posterior(r)
            );
        }
        io::write_bytes_atomic(&out.join(BEST_FILE), text.as_bytes())?;
    }
    let mut report = report_md(cal, outcome, version);
    if let Some(r) = &res.bayes {
        report.push_str(&bayes::report::report_section(cal, &outcome.evaluations, r));
    }
    io::write_bytes_atomic(&out.join(REPORT_FILE), report.as_bytes())?;
    objective_png(cal, outcome, out)?;
    best_map_png(cal, outcome, out)?;
    if let Some(r) = &res.bayes {
        bayes::report::write_files(cal, r, out)?;
    }
    Ok(())
}

/// Objective against evaluation index (failed runs left out) and the best so far.
fn objective_png(cal: &Calibration, res: &Outcome, out: &Path) -> Result<(), CalibError> {
    let ok: Vec<&Evaluation> = res.evaluations.iter().filter(|e| e.ok()).collect();
    if ok.is_empty() {
        return Ok(());
    }
    let x: Vec<f64> = ok.iter().map(|e| e.index as f64).collect();
    let y: Vec<f64> = ok.iter().map(|e| e.objective).collect();
    let mut run_min = f64::INFINITY;
    let yb: Vec<f64> = y
        .iter()
        .map(|v| {
            run_min = run_min.min(*v);
            run_min
        })
        .collect();
    let log_y = y.iter().all(|v| *v > 0.0);
    let spec = plot::XySpec {
        title: &format!("calibration against {}", cal.site.name),
        x_label: "evaluation",
        y_label: "objective J",
        log_x: false,
        log_y,
        curves: &[
            plot::Curve {
                label: "J of each run",
                x: &x,
                y: &y,
            },
            plot::Curve {
                label: "best so far",
                x: &x,
                y: &yb,
            },
        ],
    };
    plot::xy_png(&out.join("objective.png"), &spec)?;
    Ok(())
}

/// The best run's hits, false alarms and misses on the terrain, with the observations.
fn best_map_png(cal: &Calibration, res: &Outcome, out: &Path) -> Result<(), CalibError> {
    let (Some((_, m)), Some(b)) = (&res.best, res.best_evaluation()) else {
        return Ok(());
    };
    let (_, scene) = cal.base.variant(&overrides_for(&cal.params, &b.params))?;
    let field = Raster {
        geom: res.geom.clone(),
        data: m.classes.clone(),
    };
    let obs: Vec<_> = cal.site.affected.clone().unwrap_or_default();
    let overlays = [Overlay {
        polygons: &obs,
        lines: &[],
        points: &cal.site.runout_points,
        color: (20, 20, 20),
        label: "observed",
    }];
    let names: Vec<String> = cal
        .params
        .iter()
        .zip(&b.params)
        .map(|(p, v)| format!("{} = {v:.4}", p.name))
        .collect();
    let spec = plot::MapSpec {
        title: &format!("best run: {}", names.join(", ")),
        dem: &scene.dem,
        layer: MapLayer {
            field: &field,
            label: "1 TP (hit), 2 FP (false alarm), 3 FN (miss)",
            log_scale: false,
            min_visible: 0.5,
        },
        overlays: &overlays,
        contours: &[],
        range: None,
    };
    plot::map_png(&out.join("best_map.png"), &spec)?;
    Ok(())
}

/// The warning about the evaluations that ended on a limit with more than 1 % of their volume
/// still moving (`Evaluation::unfinished`), if any: their outlines are of avalanches still
/// under way, so their objectives measure the numerics' stop, not the model.
pub fn unfinished_warning(evals: &[Evaluation]) -> Option<String> {
    let un: Vec<&Evaluation> = evals.iter().filter(|e| e.unfinished).collect();
    let worst = un
        .iter()
        .filter_map(|e| e.moving_fraction)
        .fold(0.0f64, f64::max);
    (!un.is_empty()).then(|| {
        format!(
            "UNFINISHED: {} of {} simulations ended on numerics.t_end_s, numerics.max_steps or the kinetic-energy rule with more than 1 % of the volume still moving (up to {:.1} %; trace.csv's moving_fraction): their outlines may be of avalanches still under way. Raise the limit, or with the kinetic-energy rule use numerics.stop = \"moving_volume\"",
            un.len(),
            evals.len(),
            100.0 * worst
        )
    })
}

/// The warning about the evaluations that lost more than 1 % of their volume off the terrain
/// (`solver::OUTFLOW_WARN_FRACTION`), if any: their outlines and deposits stop at the DEM's
/// edge, so the fit compares a truncated avalanche.
pub fn outflow_warning(evals: &[Evaluation]) -> Option<String> {
    let lost: Vec<f64> = evals
        .iter()
        .filter_map(|e| e.outflow_fraction)
        .filter(|f| *f > granava_core::solver::OUTFLOW_WARN_FRACTION)
        .collect();
    (!lost.is_empty()).then(|| {
        format!(
            "LEFT THE TERRAIN: {} of {} simulations lost more than 1 % of their volume across the DEM's edge or into NODATA (up to {:.1} %): their outlines, runouts and deposits stop where the terrain stops, so the fit compares truncated avalanches. Extend the DEM downhill (or fill its NODATA)",
            lost.len(),
            evals.len(),
            100.0 * lost.iter().fold(0.0f64, |a, b| a.max(*b))
        )
    })
}

/// The warnings about the simulations a calibration ran: unfinished, lost off the terrain.
pub fn run_warnings(evals: &[Evaluation]) -> Vec<String> {
    [unfinished_warning(evals), outflow_warning(evals)]
        .into_iter()
        .flatten()
        .collect()
}

/// The optimiser's part of report.md (the whole of it without `[bayes]`).
fn report_md(cal: &Calibration, res: &Outcome, version: &str) -> String {
    let mut s = String::new();
    let failed = res.evaluations.iter().filter(|e| !e.ok()).count();
    s.push_str(&format!("# Calibration: {}\n\n", cal.site.name));
    for w in run_warnings(&res.evaluations) {
        s.push_str(&format!("> **{w}**\n\n"));
    }
    s.push_str(&format!(
        "- calibration file: `{}`\n- site: `{}`\n- scene: `{}`\n- method: {}; stopped: {}\n- simulations: {} ({} failed)\n- wall time: {:.1} s\n- {version}\n\n",
        cal.path.display(),
        cal.site.path.display(),
        cal.site.scene_path.display(),
        res.method,
        res.stop,
        res.evaluations.len(),
        failed,
        res.wall_s
    ));
    match res.best_evaluation() {
        None => s.push_str("No simulation succeeded: no best parameters.\n"),
        Some(b) => {
            s.push_str(&format!(
                "## Best parameters (evaluation {})\n\n| parameter | value | min | max | start |\n|---|---|---|---|---|\n",
                b.index
            ));
            for (p, v) in cal.params.iter().zip(&b.params) {
                s.push_str(&format!(
                    "| `{}` | {v:.6} | {} | {} | {} |\n",
                    p.name, p.min, p.max, p.start
                ));
            }
            if let Some(r) = &b.report {
                s.push_str(&format!(
                    "\n## Metrics of the best run\n\n| metric | value |\n|---|---|\n| objective J | {:.6} |\n| soft CSI | {} |\n| CSI | {:.4} |\n| TPR | {:.4} |\n| FPR | {:.4} |\n| HSS | {:.4} |\n| D2PC | {:.4} |\n| FoC | {} |\n| simulated runout (m) | {} |\n| observed runout (m) | {} |\n| runout difference (m) | {} |\n| simulated volume (m³) | {} |\n| volume log distance | {} |\n",
                    b.objective,
                    numfmt::fixed_or_na(r.soft_csi, 4),
                    r.csi,
                    r.tpr,
                    r.fpr,
                    r.hss,
                    r.d2pc,
                    numfmt::fixed_or_na(r.foc, 4),
                    numfmt::fixed_or_na(r.sim_runout_m, 4),
                    numfmt::fixed_or_na(r.obs_runout_m, 4),
                    numfmt::fixed_or_na(r.runout_difference_m, 4),
                    numfmt::fixed_or_na(r.sim_volume_m3, 4),
                    numfmt::fixed_or_na(r.volume_log_distance, 4),
                ));
            }
            s.push_str(&format!(
                "\nObjective weights: {:?}\n\nFiles: `trace.csv` (every evaluation), `best.toml`, `objective.png`, `best_map.png`, `calibration.resolved.toml`.\n",
                cal.file.objective
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eval(index: usize, moving: Option<f64>, unfinished: bool) -> Evaluation {
        Evaluation {
            index,
            params: vec![0.1],
            report: None,
            objective: 1.0,
            wall_s: 0.0,
            status: "ok".into(),
            phase: "optimiser",
            flow_volumes_m3: Vec::new(),
            front_positions_m: Vec::new(),
            point_values: Vec::new(),
            log_likelihood: None,
            own_soft_csi: None,
            moving_fraction: moving,
            unfinished,
            outflow_fraction: moving.map(|_| 0.0),
        }
    }

    #[test]
    fn unfinished_evaluations_are_counted_with_the_worst_fraction() {
        let evals = [
            eval(0, Some(0.0005), false),
            eval(1, Some(0.31), true),
            eval(2, None, false),
            eval(3, Some(0.07), true),
        ];
        let w = unfinished_warning(&evals).expect("a warning");
        assert!(w.starts_with("UNFINISHED: 2 of 4 simulations"), "{w}");
        assert!(w.contains("31.0 %"), "{w}");
        assert_eq!(unfinished_warning(&evals[..1]), None);
    }

    #[test]
    fn evaluations_that_lost_snow_off_the_terrain_are_counted_with_the_worst_share() {
        let mut evals: Vec<Evaluation> = (0..4).map(|i| eval(i, Some(0.0), false)).collect();
        evals[1].outflow_fraction = Some(0.42);
        evals[2].outflow_fraction = Some(0.005);
        evals[3].outflow_fraction = Some(0.03);
        let w = outflow_warning(&evals).expect("a warning");
        assert!(w.starts_with("LEFT THE TERRAIN: 2 of 4 simulations"), "{w}");
        assert!(w.contains("42.0 %"), "{w}");
        assert_eq!(outflow_warning(&evals[..1]), None);
        assert_eq!(run_warnings(&evals), vec![w]);
    }
}
