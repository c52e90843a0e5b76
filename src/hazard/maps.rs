//! The outputs of an ensemble, from its accumulators: probability, standard-error and
//! percentile rasters, their PNG maps, `members.csv`, the runout exceedance curve,
//! `ensemble.resolved.toml` and `report.md`. The rasters are functions of the integer counts
//! only (p = count / n_ok), so they are bit-identical however the members were run.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::accum::{Accum, MemberRow};
use super::{Ensemble, Field, HazardError};
use crate::io;
use crate::numfmt::shortest;
use crate::plot::{self, MapLayer, Overlay};
use crate::terrain::{Polyline, Raster};

/// Contour levels of the probability maps (%).
pub const PROB_CONTOURS: [f64; 4] = [1.0, 10.0, 50.0, 90.0];
/// Confidence level of the runout band (Dvoretzky–Kiefer–Wolfowitz, simultaneous).
pub const BAND_ALPHA: f64 = 0.05;

/// How the members were run (for the report; never used by the maps).
#[derive(Clone, Debug, Default)]
pub struct RunInfo {
    /// Wall time of this command (s) and members it ran, if it ran members.
    pub wall_s: Option<f64>,
    pub ran: usize,
    pub resumed: usize,
    pub threads: usize,
    /// Parts merged (0: one unsharded run).
    pub parts: usize,
    pub peak_rss_mib: Option<f64>,
}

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
/// runout, with a DKW 95 % band; members without a runout (nothing above the pressure threshold
/// in the corridor) count as never exceeding. None when no member has a runout.
pub fn runout_curve(rows: &[&MemberRow]) -> Option<(Vec<RunoutPoint>, f64)> {
    let ok: Vec<&&MemberRow> = rows.iter().filter(|r| r.ok()).collect();
    let n = ok.len();
    let mut r: Vec<f64> = ok.iter().filter_map(|r| r.runout_m).collect();
    if n == 0 || r.is_empty() {
        return None;
    }
    r.sort_by(f64::total_cmp);
    let eps = ((2.0 / BAND_ALPHA).ln() / (2.0 * n as f64)).sqrt();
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

/// Writes every output of an ensemble into `dir`.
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
    let n_ok = acc.n_ok();
    let n_failed = acc.n_failed();
    let fmt = ens.file.output.format;
    let ext = fmt.extension();
    let scene = &ens.base.scene;
    let g = &scene.dem.geom;
    let inside: Vec<bool> = scene.dem.data.iter().map(|z| z.is_finite()).collect();
    let mut maps = Vec::new();
    let mut rasters = Vec::new();
    let name = ens
        .base
        .file
        .name
        .clone()
        .unwrap_or_else(|| "ensemble".into());
    let (release, observed) = ens.outlines();
    let inflow: Vec<Polyline> = scene
        .inflow
        .iter()
        .map(|i| Polyline {
            points: i.segment.to_vec(),
        })
        .collect();
    let thalweg: Vec<Polyline> = scene.thalweg.iter().cloned().collect();
    let mut overlays = vec![Overlay {
        polygons: release,
        lines: &inflow,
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
            lines: &thalweg,
            points: &[],
            color: (60, 60, 60),
            label: "thalweg",
        });
    }
    let raster = |data: Vec<f64>| Raster {
        geom: g.clone(),
        data,
    };

    // Exceedance probabilities and their standard errors.
    struct SeLine {
        what: String,
        cells_any: usize,
        max_se: f64,
        max_pq: f64,
    }
    let mut se_lines = Vec::new();
    if n_ok > 0 {
        let n = n_ok as f64;
        for (t, &(f, thr)) in acc.layout.thresholds.iter().enumerate() {
            let stem = prob_stem(f, thr);
            let p: Vec<f64> = acc.exceed[t]
                .iter()
                .zip(&inside)
                .map(|(c, ins)| if *ins { *c as f64 / n } else { f64::NAN })
                .collect();
            let se: Vec<f64> = p.iter().map(|p| (p * (1.0 - p) / n).sqrt()).collect();
            let max_pq = p
                .iter()
                .filter(|v| v.is_finite())
                .map(|p| p * (1.0 - p))
                .fold(0.0, f64::max);
            se_lines.push(SeLine {
                what: format!("P({} > {} {})", f.name(), shortest(thr), f.label().1),
                cells_any: acc.exceed[t].iter().filter(|c| **c > 0).count(),
                max_se: (max_pq / n).sqrt(),
                max_pq,
            });
            let pp = dir.join(format!("{stem}.{ext}"));
            io::write_raster(&pp, &raster(p.clone()), fmt).map_err(herr)?;
            rasters.push(pp);
            let sp = dir.join(format!("se_{stem}.{ext}"));
            io::write_raster(&sp, &raster(se), fmt).map_err(herr)?;
            rasters.push(sp);
            let pct = raster(p.iter().map(|v| v * 100.0).collect());
            let png = dir.join(format!("{stem}.png"));
            let (words, unit) = f.label();
            let spec = plot::MapSpec {
                title: &format!(
                    "{name}: P({words} > {} {unit}), {n_ok} members",
                    shortest(thr)
                ),
                dem: &scene.dem,
                layer: MapLayer {
                    field: &pct,
                    label: "probability (%)",
                    log_scale: false,
                    min_visible: 0.0,
                },
                overlays: &overlays,
                contours: &PROB_CONTOURS,
                range: Some((0.0, 100.0)),
            };
            plot::map_png(&png, &spec).map_err(herr)?;
            maps.push(png);
        }
        // Percentile maps.
        for (h, &(f, bins)) in acc.layout.hists.iter().enumerate() {
            let qs = ens
                .percentiles
                .iter()
                .find(|(g, _)| *g == f)
                .map(|(_, q)| q.clone())
                .unwrap_or_default();
            for q in qs {
                let stem = pct_stem(f, q);
                let v: Vec<f64> = (0..g.len())
                    .map(|c| {
                        if !inside[c] {
                            f64::NAN
                        } else {
                            acc.cell_hist(h, c)
                                .map_or(0.0, |cnt| bins.percentile(cnt, n_ok, q / 100.0))
                        }
                    })
                    .collect();
                let rp = dir.join(format!("{stem}.{ext}"));
                let r = raster(v);
                io::write_raster(&rp, &r, fmt).map_err(herr)?;
                rasters.push(rp);
                let png = dir.join(format!("{stem}.png"));
                let (words, unit) = f.label();
                let spec = plot::MapSpec {
                    title: &format!(
                        "{name}: {}th percentile of {words}, {n_ok} members",
                        shortest(q)
                    ),
                    dem: &scene.dem,
                    layer: MapLayer {
                        field: &r,
                        label: &format!("{words} ({unit})"),
                        log_scale: true,
                        min_visible: bins.floor,
                    },
                    overlays: &overlays,
                    contours: &[],
                    range: None,
                };
                plot::map_png(&png, &spec).map_err(herr)?;
                maps.push(png);
            }
        }
    }

    // Runout exceedance curve.
    let rows: Vec<&MemberRow> = acc.rows.values().collect();
    let runout_note;
    let curve = if scene.thalweg.is_none() {
        runout_note = "no thalweg in the scene: no runout exceedance curve".to_string();
        None
    } else {
        match runout_curve(&rows) {
            None => {
                runout_note = "no member has a runout (nothing above the pressure threshold along the thalweg)".to_string();
                None
            }
            Some((pts, eps)) => {
                runout_note = format!(
                    "runout_exceedance.csv/.png: P(runout > s) over {n_ok} members with a {:.0} % DKW band (±{eps:.3})",
                    100.0 * (1.0 - BAND_ALPHA)
                );
                Some((pts, eps))
            }
        }
    };
    if let Some((pts, eps)) = &curve {
        let eps = *eps;
        io::write_with_atomic(&dir.join("runout_exceedance.csv"), |w| {
            writeln!(w, "runout_m,p_exceed,p_lower,p_upper")?;
            for p in pts {
                writeln!(w, "{},{},{},{}", p.runout_m, p.p, p.lower, p.upper)?;
            }
            Ok(())
        })
        .map_err(herr)?;
        // Step curves: from P(R ≥ s) down to P(R > s) at each distinct runout.
        let steps = |shift: f64| {
            let mut x = Vec::new();
            let mut y = Vec::new();
            for p in pts {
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
            title: &format!("{name}: runout exceedance, {n_ok} members"),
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
        plot::xy_png(&dir.join("runout_exceedance.png"), &spec).map_err(herr)?;
        maps.push(dir.join("runout_exceedance.png"));
    }

    // Report.
    let f = &ens.file;
    let mut r = String::new();
    // Writing to a String cannot fail, hence `let _ =` on each line below.
    let _ = writeln!(r, "# Hazard ensemble: {name}\n");
    let _ = writeln!(r, "- {}", crate::VERSION_LINE);
    let _ = writeln!(
        r,
        "- ensemble: `{}` (config hash `{:016x}`)",
        ens.path.display(),
        ens.hash
    );
    let _ = writeln!(r, "- scene: `{}`", ens.base.path.display());
    let _ = writeln!(
        r,
        "- members: {} requested, {} done: **{n_ok} ok, {n_failed} failed** (failed members are left out: every probability is a count over the {n_ok} successful members)",
        f.members,
        acc.rows.len()
    );
    let _ = writeln!(r, "- design: {:?}, seed {}", f.design, f.seed);
    for inp in &f.inputs {
        let _ = writeln!(r, "- input `{}`: {:?}", inp.name, inp.dist);
    }
    if let Some(p) = &ens.posterior {
        let _ = writeln!(
            r,
            "- posterior: `{}` ({} draws; columns {})",
            p.path.display(),
            p.rows.len(),
            p.names.join(", ")
        );
    }
    if info.parts > 0 {
        let _ = writeln!(r, "- merged from {} parts", info.parts);
    }
    let total_wall: f64 = acc.rows.values().map(|r| r.wall_s).sum();
    if let Some(w) = info.wall_s {
        let _ = writeln!(
            r,
            "- this run: {} members in {w:.1} s on {} threads ({:.0} members/hour){}",
            info.ran,
            info.threads,
            info.ran as f64 / w.max(1e-9) * 3600.0,
            if info.resumed > 0 {
                format!("; {} members resumed from a checkpoint", info.resumed)
            } else {
                String::new()
            }
        );
    }
    let _ = writeln!(
        r,
        "- sum of member wall times: {total_wall:.1} s ({:.0} members per core-hour)",
        acc.rows.len() as f64 / total_wall.max(1e-9) * 3600.0
    );
    if let Some(m) = info.peak_rss_mib {
        let _ = writeln!(
            r,
            "- peak memory (VmHWM): {m:.0} MiB; counters {:.1} MiB",
            acc.counter_bytes() as f64 / 1048576.0
        );
    }
    if n_failed > 0 {
        let _ = writeln!(r, "\n## Failed members\n");
        for row in acc.rows.values().filter(|r| !r.ok()).take(20) {
            let _ = writeln!(r, "- member {}: {}", row.member, row.reason);
        }
        if n_failed > 20 {
            let _ = writeln!(r, "- … ({} more in members.csv)", n_failed - 20);
        }
    }
    let eps = f.output.precision;
    let _ = writeln!(r, "\n## Monte Carlo error\n");
    let _ = writeln!(
        r,
        "Standard error of a probability p from n = {n_ok} members: √(p(1−p)/n) (`se_*` rasters). Members needed for a standard error of {eps} everywhere: p(1−p)/ε², **{} at p = 0.5** (the worst case); at the largest p(1−p) of each map:\n",
        (0.25 / (eps * eps)).ceil()
    );
    let _ = writeln!(
        r,
        "| map | cells with p > 0 | max standard error | max p(1−p) | members needed |"
    );
    let _ = writeln!(r, "|---|---|---|---|---|");
    for l in &se_lines {
        let _ = writeln!(
            r,
            "| {} | {} | {:.4} | {:.4} | {} |",
            l.what,
            l.cells_any,
            l.max_se,
            l.max_pq,
            (l.max_pq / (eps * eps)).ceil()
        );
    }
    let _ = writeln!(r, "\n## Outputs\n");
    for p in rasters.iter().chain(&maps) {
        if let Some(n) = p.file_name() {
            let _ = writeln!(r, "- `{}`", n.to_string_lossy());
        }
    }
    let _ = writeln!(r, "- `members.csv`, `ensemble.resolved.toml`");
    let _ = writeln!(r, "\n{runout_note}");
    let _ = writeln!(
        r,
        "\nPercentile maps come from fixed log histograms (20 bins per decade, from 0.01 m, 0.1 m/s or 0.01 kPa); 0 where the percentile lies below that floor."
    );
    let report = dir.join("report.md");
    io::write_bytes_atomic(&report, r.as_bytes()).map_err(herr)?;
    Ok(Written {
        maps,
        rasters,
        report,
    })
}
