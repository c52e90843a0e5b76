//! The outputs of an ensemble, from its accumulators: probability rasters with the ends of
//! their per-cell Wilson intervals, percentile rasters, their PNG maps, `members.csv`, the runout exceedance curve,
//! `ensemble.resolved.toml` and `report.md` (its text is [`super::report`]'s). The rasters are
//! functions of the integer counts only (p = count / n_ok), so they are bit-identical however
//! the members were run.

use std::path::{Path, PathBuf};

use super::accum::{Accum, MemberRow};
use super::report::{self, IntervalLine};
use super::{Ensemble, Field, HazardError};
use granava_core::diagnostics::{wilson, z_of_level};
use granava_core::numfmt::shortest;
use granava_core::scene::Scene;
use granava_core::terrain::{Polyline, Raster};
use granava_files::io;
use granava_files::plot::{self, MapLayer, Overlay};

pub use super::report::RunInfo;

/// Contour levels of the probability maps, as fractions of the members like the rasters,
/// legends and contour files (one convention: 0.01 is "1 in 100 members").
pub const PROB_CONTOURS: [f64; 4] = [0.01, 0.1, 0.5, 0.9];
/// Confidence level of the runout band (Dvoretzky–Kiefer–Wolfowitz, simultaneous).
pub const BAND_ALPHA: f64 = 0.05;

fn herr(e: impl std::fmt::Display) -> HazardError {
    HazardError::Other(e.to_string())
}

/// `prob_<field>_gt_<t>`.
pub fn prob_stem(f: Field, t: f64) -> String {
    format!("prob_{}_gt_{}", f.name(), shortest(t))
}

/// `p<q>_<field>`.
pub fn pct_stem(f: Field, q: f64) -> String {
    format!("p{}_{}", shortest(q), f.name())
}

/// Peak resident memory of this process (MiB), from /proc/self/status (Linux).
pub fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let l = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = l.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Writes `members.csv` (rows sorted by member index).
pub fn write_members_csv(path: &Path, ens: &Ensemble, acc: &Accum) -> Result<(), HazardError> {
    let post = ens.posterior.is_some();
    io::write_with_atomic(path, |w| {
        let mut wr = csv::Writer::from_writer(w);
        let mut head: Vec<String> = vec!["member".into(), "status".into(), "reason".into()];
        head.extend(ens.param_names.iter().cloned());
        if post {
            head.push("posterior_row".into());
        }
        for h in [
            "runout_m",
            "released_m3",
            "final_volume_m3",
            "deposited_m3",
            "max_speed_m_s",
            "max_depth_m",
            "outflow_m3",
            "outflow_fraction",
            "wall_s",
        ] {
            head.push(h.into());
        }
        wr.write_record(&head).map_err(std::io::Error::other)?;
        let o = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
        for r in acc.rows.values() {
            let mut rec: Vec<String> =
                vec![r.member.to_string(), r.status.clone(), r.reason.clone()];
            rec.extend(r.params.iter().map(|v| format!("{v}")));
            if post {
                rec.push(r.posterior_row.map(|k| k.to_string()).unwrap_or_default());
            }
            rec.extend([
                o(r.runout_m),
                o(r.released_m3),
                o(r.final_volume_m3),
                o(r.deposited_m3),
                o(r.max_speed_m_s),
                o(r.max_depth_m),
                o(r.outflow_m3),
                o(r.outflow_fraction),
                format!("{:.3}", r.wall_s),
            ]);
            wr.write_record(&rec).map_err(std::io::Error::other)?;
        }
        wr.flush()
    })
    .map_err(herr)
}

/// One point of the runout exceedance curve.
#[derive(Clone, Debug, PartialEq)]
pub struct RunoutPoint {
    pub runout_m: f64,
    /// P(runout > s).
    pub p: f64,
    /// P(runout ≥ s).
    pub p_ge: f64,
    pub lower: f64,
    pub upper: f64,
}

/// The empirical survival function of the runouts of the successful members, at each distinct
/// runout, with a DKW 95 % band over `n_eff` members: the effective number (n·E/(n + E) with a
/// posterior of ESS E, `Ensemble::interval_n`), since autocorrelated posterior rows are worth
/// fewer independent members than there are; members without a runout (nothing above the
/// pressure threshold in the corridor) count as never exceeding. None when no member has a
/// runout.
pub fn runout_curve(rows: &[&MemberRow], n_eff: f64) -> Option<(Vec<RunoutPoint>, f64)> {
    let ok: Vec<&&MemberRow> = rows.iter().filter(|r| r.ok()).collect();
    let n = ok.len();
    let mut r: Vec<f64> = ok.iter().filter_map(|r| r.runout_m).collect();
    if n == 0 || r.is_empty() {
        return None;
    }
    r.sort_by(f64::total_cmp);
    let eps = ((2.0 / BAND_ALPHA).ln() / (2.0 * n_eff.min(n as f64).max(1.0))).sqrt();
    let mut pts = Vec::new();
    let mut k = 0;
    while k < r.len() {
        let s = r[k];
        let p_ge = (r.len() - k) as f64 / n as f64;
        while k < r.len() && r[k] <= s {
            k += 1;
        }
        let p = (r.len() - k) as f64 / n as f64;
        pts.push(RunoutPoint {
            runout_m: s,
            p,
            p_ge,
            lower: (p - eps).max(0.0),
            upper: (p + eps).min(1.0),
        });
    }
    Some((pts, eps))
}

/// Everything written, for the final listing.
pub struct Written {
    pub maps: Vec<PathBuf>,
    pub rasters: Vec<PathBuf>,
    pub report: PathBuf,
}

/// Writes every output of an ensemble into `dir`, in this order: `ensemble.resolved.toml`,
/// `members.csv`, per threshold its probability and interval rasters and map, per
/// percentile its raster and map, the runout exceedance curve, `report.md`.
pub fn write_outputs(
    ens: &Ensemble,
    acc: &Accum,
    dir: &Path,
    info: &RunInfo,
) -> Result<Written, HazardError> {
    std::fs::create_dir_all(dir).map_err(|e| herr(format!("creating {}: {e}", dir.display())))?;
    io::write_bytes_atomic(
        &dir.join("ensemble.resolved.toml"),
        ens.resolved_toml().as_bytes(),
    )
    .map_err(herr)?;
    write_members_csv(&dir.join("members.csv"), ens, acc)?;
    let scene = &ens.base.scene;
    let name = ens
        .base
        .file
        .name
        .clone()
        .unwrap_or_else(|| "ensemble".into());
    let inflow = inflow_lines(scene);
    let thalweg: Vec<Polyline> = scene.thalweg.iter().cloned().collect();
    let overlays = overlays(ens, &inflow, &thalweg);
    let mut cx = MapContext {
        dir,
        fmt: ens.file.output.format,
        name: &name,
        dem: &scene.dem,
        inside: scene.dem.data.iter().map(|z| z.is_finite()).collect(),
        overlays: &overlays,
        n_ok: acc.n_ok(),
        n_failed: acc.n_failed(),
        interval_n: ens.interval_n(acc.n_ok()),
        z: z_of_level(ens.file.output.ci_level),
        ci_level: ens.file.output.ci_level,
        rasters: Vec::new(),
        maps: Vec::new(),
    };
    let mut ci_lines = Vec::new();
    if cx.n_ok > 0 {
        ci_lines = write_probability_maps(&mut cx, acc)?;
        write_percentile_maps(&mut cx, ens, acc)?;
    }
    let runout_note = write_runout_curve(&mut cx, scene, acc)?;
    let text = report::text(
        ens,
        acc,
        info,
        &name,
        &ci_lines,
        cx.rasters.iter().chain(&cx.maps),
        &runout_note,
    );
    let report = dir.join("report.md");
    io::write_bytes_atomic(&report, text.as_bytes()).map_err(herr)?;
    Ok(Written {
        maps: cx.maps,
        rasters: cx.rasters,
        report,
    })
}

/// The scene's inflow segments as lines to draw.
fn inflow_lines(scene: &Scene) -> Vec<Polyline> {
    scene
        .inflow
        .iter()
        .map(|i| Polyline {
            points: i.segment.to_vec(),
        })
        .collect()
}

/// What every map shows over the terrain: the release (outline and inflow lines), the observed
/// outline and the thalweg where there are any.
fn overlays<'a>(
    ens: &'a Ensemble,
    inflow: &'a [Polyline],
    thalweg: &'a [Polyline],
) -> Vec<Overlay<'a>> {
    let (release, observed) = ens.outlines();
    let mut overlays = vec![Overlay {
        polygons: release,
        lines: inflow,
        points: &[],
        color: (20, 20, 160),
        label: "release",
    }];
    if !observed.is_empty() {
        overlays.push(Overlay {
            polygons: observed,
            lines: &[],
            points: &[],
            color: (220, 20, 20),
            label: "observed outline",
        });
    }
    if !thalweg.is_empty() {
        overlays.push(Overlay {
            polygons: &[],
            lines: thalweg,
            points: &[],
            color: (60, 60, 60),
            label: "thalweg",
        });
    }
    overlays
}

/// What the rasters and maps of one ensemble share, and the files written so far.
struct MapContext<'a> {
    dir: &'a Path,
    fmt: io::RasterFormat,
    /// The scene's name, for titles.
    name: &'a str,
    dem: &'a Raster<f64>,
    /// Cells inside the DEM (finite elevation); NaN elsewhere in every raster.
    inside: Vec<bool>,
    overlays: &'a [Overlay<'a>],
    n_ok: u64,
    /// Members that failed: their outcomes are unknown.
    n_failed: u64,
    /// Trials of the Wilson intervals: n_ok, or the effective members with a posterior.
    interval_n: f64,
    /// Normal quantile of the intervals' level.
    z: f64,
    /// The intervals' level (0–1), for the rasters' descriptions.
    ci_level: f64,
    rasters: Vec<PathBuf>,
    maps: Vec<PathBuf>,
}

impl MapContext<'_> {
    fn raster(&self, data: Vec<f64>) -> Raster<f64> {
        Raster {
            geom: self.dem.geom.clone(),
            data,
        }
    }

    /// Writes `<stem>.<ext>` with what its band holds, and its QGIS style `<stem>.qml`
    /// (probabilities on a fixed 0–1 ramp, other fields from 0 to their largest value), and
    /// returns the raster (for its map).
    fn write_raster(
        &mut self,
        stem: &str,
        data: Vec<f64>,
        band: io::Band,
    ) -> Result<Raster<f64>, HazardError> {
        let path = self.dir.join(format!("{stem}.{}", self.fmt.extension()));
        let r = self.raster(data);
        io::write_raster_band(&path, &r, self.fmt, Some(&band)).map_err(herr)?;
        self.rasters.push(path);
        let range = (band.unit == "1").then_some((0.0, 1.0));
        let qml = plot::raster_qml(&r, &band.unit, range, true);
        let path = self.dir.join(format!("{stem}.qml"));
        io::write_bytes_atomic(&path, qml.as_bytes()).map_err(herr)?;
        self.rasters.push(path);
        Ok(r)
    }

    /// Writes `<stem>_contours.geojson`: per level of [`PROB_CONTOURS`], the outline of the
    /// cells with p ≥ level as polygons with the property `probability` (the level), in the
    /// DEM's CRS (the hazard zones a planner draws from the map; cell edges, so each polygon
    /// holds exactly the cells of the raster at or above its level), and its QGIS style
    /// `<stem>_contours.qml` (outlines in the map's colours, no fill). Levels no cell reaches
    /// are left out.
    fn write_contours(&mut self, stem: &str, p: &[f64]) -> Result<(), HazardError> {
        let g = &self.dem.geom;
        let mut polys = Vec::new();
        for level in PROB_CONTOURS {
            // p = k/n and the level are both correctly rounded, and k/n ≥ level exactly
            // implies the same of the rounded values: the comparison is exact (25/250 = 0.1).
            let mask: Vec<bool> = p.iter().map(|v| *v >= level).collect();
            for poly in granava_core::terrain::trace_mask(g, &mask) {
                polys.push((poly, level));
            }
        }
        let features: Vec<_> = polys
            .iter()
            .map(|(poly, level)| (poly, vec![("probability", *level)]))
            .collect();
        let path = self.dir.join(format!("{stem}_contours.geojson"));
        io::write_features_geojson(&path, &features, g.crs_wkt.as_deref()).map_err(herr)?;
        self.rasters.push(path);
        let qml = plot::contours_qml("probability", &PROB_CONTOURS, &|v| {
            format!("p ≥ {}", shortest(v))
        });
        let path = self.dir.join(format!("{stem}_contours.qml"));
        io::write_bytes_atomic(&path, qml.as_bytes()).map_err(herr)?;
        self.rasters.push(path);
        Ok(())
    }

    /// Writes the map `<stem>.png` of `layer` over the terrain and the overlays.
    fn write_map(
        &mut self,
        stem: &str,
        title: &str,
        layer: MapLayer,
        contours: &[f64],
        range: Option<(f64, f64)>,
    ) -> Result<(), HazardError> {
        let png = self.dir.join(format!("{stem}.png"));
        let spec = plot::MapSpec {
            title,
            dem: self.dem,
            layer,
            overlays: self.overlays,
            contours,
            range,
        };
        plot::map_png(&png, &spec).map_err(herr)?;
        self.maps.push(png);
        Ok(())
    }
}

/// Per threshold, in file order: the probability raster, the two ends of its Wilson interval
/// (`ci_low_…`, `ci_high_…`) and the probability map (%). Returns the report's interval lines.
fn write_probability_maps(
    cx: &mut MapContext,
    acc: &Accum,
) -> Result<Vec<IntervalLine>, HazardError> {
    let n = cx.n_ok as f64;
    let mut lines = Vec::new();
    for (t, &(f, thr)) in acc.layout.thresholds.iter().enumerate() {
        let stem = prob_stem(f, thr);
        let p: Vec<f64> = acc.exceed[t]
            .iter()
            .zip(&cx.inside)
            .map(|(c, ins)| if *ins { *c as f64 / n } else { f64::NAN })
            .collect();
        let ci: Vec<(f64, f64)> = p
            .iter()
            .map(|p| {
                if p.is_finite() {
                    wilson(*p, cx.interval_n, cx.z)
                } else {
                    (f64::NAN, f64::NAN)
                }
            })
            .collect();
        lines.push(interval_line(cx, acc, t, &p, &ci));
        let (words, unit) = f.label();
        let event = format!("{words} > {} {unit}", shortest(thr));
        let fraction = |description: String| io::Band {
            description,
            unit: "1".into(),
        };
        let r = cx.write_raster(
            &stem,
            p.clone(),
            fraction(format!(
                "probability that {event}: fraction of the {} members (0–1)",
                cx.n_ok
            )),
        )?;
        cx.write_contours(&stem, &p)?;
        let level = shortest(cx.ci_level * 100.0);
        for (end, k) in [("lower", 0), ("upper", 1)] {
            cx.write_raster(
                &format!("ci_{}_{stem}", if k == 0 { "low" } else { "high" }),
                ci.iter().map(|c| if k == 0 { c.0 } else { c.1 }).collect(),
                fraction(format!(
                    "{end} end of the {level} % Wilson interval of the probability that {event} (0–1)"
                )),
            )?;
        }
        if cx.n_failed > 0 {
            write_failure_bounds(cx, acc, t, &stem, &event)?;
        }
        let title = format!("{}: P({event}), {} members", cx.name, cx.n_ok);
        let layer = MapLayer {
            field: &r,
            label: "probability",
            log_scale: false,
            min_visible: 0.0,
        };
        cx.write_map(&stem, &title, layer, &PROB_CONTOURS, Some((0.0, 1.0)))?;
    }
    Ok(lines)
}

/// The bounds of threshold `t`'s probability over all members when some failed: p̂ = k/n_ok
/// is P(exceed | success); whatever the f failed members would have done, the unconditional
/// share of all N members lies in [k/N, (k + f)/N].
fn write_failure_bounds(
    cx: &mut MapContext,
    acc: &Accum,
    t: usize,
    stem: &str,
    event: &str,
) -> Result<(), HazardError> {
    let all = (cx.n_ok + cx.n_failed) as f64;
    for (name, extra, counted) in [
        ("low", 0.0, "not exceeding"),
        ("high", cx.n_failed as f64, "exceeding"),
    ] {
        let v: Vec<f64> = acc.exceed[t]
            .iter()
            .zip(&cx.inside)
            .map(|(c, ins)| {
                if *ins {
                    (*c as f64 + extra) / all
                } else {
                    f64::NAN
                }
            })
            .collect();
        let band = io::Band {
            description: format!(
                "probability that {event} over all {all} members, the {} failed ones counted as {counted} (0–1)",
                cx.n_failed
            ),
            unit: "1".into(),
        };
        cx.write_raster(&format!("bound_{name}_{stem}"), v, band)?;
    }
    Ok(())
}

/// The report's line of threshold `t`: cells with p̂ > 0, the widest interval (first cell
/// in row order among equals) and where it is, the largest p̂(1 − p̂).
fn interval_line(
    cx: &MapContext,
    acc: &Accum,
    t: usize,
    p: &[f64],
    ci: &[(f64, f64)],
) -> IntervalLine {
    let (f, thr) = acc.layout.thresholds[t];
    let mut widest = 0;
    for (c, (lo, hi)) in ci.iter().enumerate() {
        let (l0, h0) = ci[widest];
        if hi - lo > h0 - l0 || !(h0 - l0).is_finite() {
            widest = c;
        }
    }
    let g = &cx.dem.geom;
    IntervalLine {
        what: format!("P({} > {} {})", f.name(), shortest(thr), f.label().1),
        cells_any: acc.exceed[t].iter().filter(|c| **c > 0).count(),
        widest_p: p[widest],
        widest: ci[widest],
        widest_xy: g.center(widest % g.ncols, widest / g.ncols),
        max_pq: p
            .iter()
            .filter(|v| v.is_finite())
            .map(|p| p * (1.0 - p))
            .fold(0.0, f64::max),
    }
}

/// Per histogram field, per percentile asked for: its raster (from the fixed log histograms;
/// 0 below their floor) and its map.
fn write_percentile_maps(
    cx: &mut MapContext,
    ens: &Ensemble,
    acc: &Accum,
) -> Result<(), HazardError> {
    for (h, &(f, bins)) in acc.layout.hists.iter().enumerate() {
        let qs = ens
            .percentiles
            .iter()
            .find(|(g, _)| *g == f)
            .map(|(_, q)| q.clone())
            .unwrap_or_default();
        for q in qs {
            let stem = pct_stem(f, q);
            let v: Vec<f64> = (0..cx.dem.geom.len())
                .map(|c| {
                    if !cx.inside[c] {
                        f64::NAN
                    } else {
                        acc.cell_hist(h, c)
                            .map_or(0.0, |cnt| bins.percentile(cnt, cx.n_ok, q / 100.0))
                    }
                })
                .collect();
            let (words, unit) = f.label();
            let band = io::Band {
                description: format!(
                    "{}th percentile over the {} members of the {words}",
                    shortest(q),
                    cx.n_ok
                ),
                unit: unit.into(),
            };
            let r = cx.write_raster(&stem, v, band)?;
            let title = format!(
                "{}: {}th percentile of {words}, {} members",
                cx.name,
                shortest(q),
                cx.n_ok
            );
            let layer = MapLayer {
                field: &r,
                label: &format!("{words} ({unit})"),
                log_scale: true,
                min_visible: bins.floor,
            };
            cx.write_map(&stem, &title, layer, &[], None)?;
        }
    }
    Ok(())
}

/// Writes `runout_exceedance.csv` and `.png` when there is a curve; returns the report's line
/// on it (what was written, or why nothing was).
fn write_runout_curve(
    cx: &mut MapContext,
    scene: &Scene,
    acc: &Accum,
) -> Result<String, HazardError> {
    if scene.thalweg.is_none() {
        return Ok("no thalweg in the scene: no runout exceedance curve".to_string());
    }
    let rows: Vec<&MemberRow> = acc.rows.values().collect();
    let Some((pts, eps)) = runout_curve(&rows, cx.interval_n) else {
        return Ok(
            "no member has a runout (nothing above the pressure threshold along the thalweg)"
                .to_string(),
        );
    };
    let n_ok = cx.n_ok;
    io::write_with_atomic(&cx.dir.join("runout_exceedance.csv"), |w| {
        writeln!(w, "runout_m,p_exceed,p_lower,p_upper")?;
        for p in &pts {
            writeln!(w, "{},{},{},{}", p.runout_m, p.p, p.lower, p.upper)?;
        }
        Ok(())
    })
    .map_err(herr)?;
    // Step curves: from P(R ≥ s) down to P(R > s) at each distinct runout.
    let steps = |shift: f64| {
        let mut x = Vec::new();
        let mut y = Vec::new();
        for p in &pts {
            x.push(p.runout_m);
            y.push((p.p_ge + shift).clamp(0.0, 1.0));
            x.push(p.runout_m);
            y.push((p.p + shift).clamp(0.0, 1.0));
        }
        (x, y)
    };
    let (x, y) = steps(0.0);
    let (xl, yl) = steps(-eps);
    let (xu, yu) = steps(eps);
    let spec = plot::XySpec {
        title: &format!("{}: runout exceedance, {n_ok} members", cx.name),
        x_label: "runout along the thalweg s (m)",
        y_label: "P(runout > s)",
        log_x: false,
        log_y: false,
        curves: &[
            plot::Curve {
                label: "P(runout > s)",
                x: &x,
                y: &y,
            },
            plot::Curve {
                label: "95 % band (DKW), lower",
                x: &xl,
                y: &yl,
            },
            plot::Curve {
                label: "95 % band (DKW), upper",
                x: &xu,
                y: &yu,
            },
        ],
    };
    plot::xy_png(&cx.dir.join("runout_exceedance.png"), &spec).map_err(herr)?;
    cx.maps.push(cx.dir.join("runout_exceedance.png"));
    Ok(format!(
        "runout_exceedance.csv/.png: P(runout > s) over {n_ok} members with a {:.0} % DKW band (±{eps:.3}, over {:.1} effective members)",
        100.0 * (1.0 - BAND_ALPHA),
        cx.interval_n.min(n_ok as f64)
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The DKW band is ±√(ln(2/α)/(2 n_eff)): over the effective number of members when a
    /// posterior's autocorrelated rows are worth fewer (a quarter of them: twice as wide),
    /// never over more members than succeeded, and the curve itself does not move with it.
    #[test]
    fn the_runout_band_is_over_the_effective_members() {
        let rows: Vec<MemberRow> = (0..100)
            .map(|i| MemberRow {
                member: i,
                status: if i % 10 == 9 { "failed" } else { "ok" }.into(),
                reason: String::new(),
                params: vec![],
                posterior_row: None,
                runout_m: Some(1000.0 + i as f64),
                released_m3: None,
                final_volume_m3: None,
                deposited_m3: None,
                max_speed_m_s: None,
                max_depth_m: None,
                outflow_m3: None,
                outflow_fraction: None,
                wall_s: 0.0,
            })
            .collect();
        let refs: Vec<&MemberRow> = rows.iter().collect();
        let (all, eps90) = runout_curve(&refs, 90.0).unwrap();
        let want = ((2.0 / BAND_ALPHA).ln() / (2.0 * 90.0)).sqrt();
        assert!((eps90 - want).abs() < 1e-15, "{eps90} {want}");
        let (quarter, eps) = runout_curve(&refs, 22.5).unwrap();
        assert!((eps - 2.0 * eps90).abs() < 1e-12, "{eps} {eps90}");
        let (_, capped) = runout_curve(&refs, 1e6).unwrap();
        assert_eq!(capped, eps90, "more effective members than successful ones");
        let p = |v: &[RunoutPoint]| v.iter().map(|x| x.p).collect::<Vec<_>>();
        assert_eq!(p(&all), p(&quarter));
        assert!(quarter.iter().all(|x| x.upper - x.p <= eps + 1e-15));
    }
}
