//! The outputs of a coverage study, written once from the records: `coverage.csv` (one row
//! per replicate and parameter), `coverage.md` (coverage per parameter and level against its
//! binomial band, the verdicts, the rank histograms' χ² tests), `coverage.png` and
//! `coverage.resolved.toml` (the resolved study, seed, version and how it ran).

use std::fmt::Write as _;
use std::path::Path;

use super::stats::{self, Verdict};
use super::{CoverageError, CoverageResult, Record, Status, Study};
use granava_core::diagnostics;
use granava_core::numfmt::shortest;
use granava_files::io;
use granava_files::plot::{SbcCoverage, SbcRanks, sbc_png};

pub const COVERAGE_CSV: &str = "coverage.csv";
pub const COVERAGE_MD: &str = "coverage.md";
pub const COVERAGE_PNG: &str = "coverage.png";
pub const RESOLVED_FILE: &str = "coverage.resolved.toml";
/// The levels of the table and of the verdicts, and those of the figure's curve.
pub const LEVELS: [f64; 2] = [0.5, 0.9];
const CURVE_LEVELS: [f64; 9] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9];
/// The family-wise error rate of a study's verdicts: the chance that a calibrated posterior
/// gets any flag.
pub const FAMILY_ALPHA: f64 = 0.05;
/// R̂ above which a replicate's chains are counted as not mixed.
pub const RHAT_MAX: f64 = 1.01;
/// The sharpness a useful posterior has: its 90 % width at most this share of the prior's
/// (a posterior equal to the prior passes every coverage check by construction).
pub const SHARP_WIDTH_RATIO: f64 = 0.7;

/// The checks that share [`FAMILY_ALPHA`]: per parameter one coverage check per level and the
/// rank histogram's χ² test. Bonferroni: each at level FAMILY_ALPHA / m.
pub fn family_checks(params: usize) -> usize {
    params * (LEVELS.len() + 1)
}

/// The confidence of each check's band under the family-wise rate.
pub fn check_conf(params: usize) -> f64 {
    1.0 - FAMILY_ALPHA / family_checks(params).max(1) as f64
}

/// The confidence of a rank-histogram bin's band (Talts et al. draw 99 %: with B bins a 95 %
/// band would be left by some bin of a calibrated posterior every few studies).
const BIN_CONF: f64 = 0.99;

/// One parameter's results over the successful replicates.
pub struct ParamCoverage {
    pub name: String,
    /// (rank, n_draws) per replicate.
    pub ranks: Vec<(usize, usize)>,
    /// Posterior CDF at the truth per replicate.
    pub pits: Vec<f64>,
}

impl ParamCoverage {
    /// Replicates whose central interval of `level` covers the truth.
    pub fn covered(&self, level: f64) -> usize {
        self.pits
            .iter()
            .filter(|p| stats::covered(**p, level))
            .count()
    }
}

/// Per parameter, its ranks and posterior CDF values over the successful replicates.
pub fn per_param(study: &Study, records: &[Record]) -> Vec<ParamCoverage> {
    study
        .cal
        .params
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let rows = records
                .iter()
                .filter(|r| r.status == Status::Ok)
                .filter_map(|r| r.param.get(k));
            let (ranks, pits) = rows.map(|q| ((q.rank, q.n_draws), q.pit)).unzip();
            ParamCoverage {
                name: p.name.clone(),
                ranks,
                pits,
            }
        })
        .collect()
}

/// Writes every output; returns their names.
pub fn write(
    study: &Study,
    out: &Path,
    res: &CoverageResult,
) -> Result<Vec<&'static str>, CoverageError> {
    let cover = per_param(study, &res.records);
    let n_ok = res
        .records
        .iter()
        .filter(|r| r.status == Status::Ok)
        .count();
    let bins = stats::auto_bins(n_ok, study.file.rank_draws, study.file.bins);
    write_csv(&out.join(COVERAGE_CSV), study, &res.records)?;
    let mut files = vec![COVERAGE_CSV];
    if n_ok > 0 {
        write_png(&out.join(COVERAGE_PNG), &cover, n_ok, bins)?;
        files.push(COVERAGE_PNG);
    }
    let md = markdown(study, res, &cover, n_ok, bins);
    io::write_bytes_atomic(&out.join(COVERAGE_MD), md.as_bytes())?;
    io::write_bytes_atomic(&out.join(RESOLVED_FILE), resolved(study, res).as_bytes())?;
    files.extend([COVERAGE_MD, RESOLVED_FILE]);
    Ok(files)
}

fn write_csv(path: &Path, study: &Study, records: &[Record]) -> Result<(), CoverageError> {
    let mut rows: Vec<Vec<String>> = vec![
        [
            "replicate",
            "parameter",
            "status",
            "truth",
            "rank",
            "n_draws",
            "pit",
            "covered_50",
            "covered_90",
            "median",
            "q05",
            "q95",
            "ess_bulk",
            "rhat",
            "width_ratio",
        ]
        .map(String::from)
        .to_vec(),
    ];
    for r in records {
        for (k, p) in study.cal.params.iter().enumerate() {
            let truth = r.truth.get(k).map_or(String::new(), |v| shortest(*v));
            let row: Vec<String> = match (r.status, r.param.get(k)) {
                (Status::Ok, Some(q)) => vec![
                    r.replicate.to_string(),
                    p.name.clone(),
                    "ok".into(),
                    truth,
                    q.rank.to_string(),
                    q.n_draws.to_string(),
                    shortest(q.pit),
                    stats::covered(q.pit, 0.5).to_string(),
                    stats::covered(q.pit, 0.9).to_string(),
                    shortest(q.median),
                    shortest(q.q05),
                    shortest(q.q95),
                    format!("{:.1}", q.ess_bulk),
                    format!("{:.4}", q.rhat),
                    format!("{:.4}", q.width_ratio),
                ],
                _ => {
                    let mut v = vec![r.replicate.to_string(), p.name.clone(), "failed".into()];
                    v.push(truth);
                    v.resize(15, String::new());
                    v
                }
            };
            rows.push(row);
        }
    }
    Ok(io::write_csv_atomic(path, &rows)?)
}

fn write_png(
    path: &Path,
    cover: &[ParamCoverage],
    n_ok: usize,
    bins: usize,
) -> Result<(), CoverageError> {
    let (lo, hi) = stats::binomial_band(n_ok, 1.0 / bins as f64, BIN_CONF);
    let hists: Vec<Vec<usize>> = cover
        .iter()
        .map(|c| stats::histogram(&c.ranks, bins))
        .collect();
    let ranks: Vec<SbcRanks> = cover
        .iter()
        .zip(&hists)
        .map(|(c, h)| SbcRanks {
            name: &c.name,
            counts: h,
            band: (lo as f64, hi as f64),
            expected: n_ok as f64 / bins as f64,
        })
        .collect();
    let conf = check_conf(cover.len());
    let band: Vec<(f64, f64)> = CURVE_LEVELS
        .iter()
        .map(|&a| {
            let (l, h) = stats::binomial_band(n_ok, a, conf);
            (l as f64 / n_ok as f64, h as f64 / n_ok as f64)
        })
        .collect();
    let curves: Vec<Vec<f64>> = cover
        .iter()
        .map(|c| {
            CURVE_LEVELS
                .iter()
                .map(|&a| c.covered(a) as f64 / n_ok as f64)
                .collect()
        })
        .collect();
    let names: Vec<&str> = cover.iter().map(|c| c.name.as_str()).collect();
    let cov = SbcCoverage {
        levels: &CURVE_LEVELS,
        band: &band,
        names: &names,
        coverage: &curves,
    };
    let title = format!("Simulation-based calibration: {n_ok} replicates");
    sbc_png(path, &title, &ranks, &cov)?;
    Ok(())
}

/// The text of `coverage.md`. Writing to a String cannot fail, hence `let _ =`.
fn markdown(
    study: &Study,
    res: &CoverageResult,
    cover: &[ParamCoverage],
    n_ok: usize,
    bins: usize,
) -> String {
    let mut s = String::new();
    let f = &study.file;
    let failed = res.records.len() - n_ok;
    let _ = writeln!(s, "# Coverage: {}\n", study.path.display());
    let _ = writeln!(s, "- {}", granava_core::VERSION_LINE);
    let _ = writeln!(s, "- calibration: `{}`", f.calibration.display());
    let _ = writeln!(s, "- scene: `{}`", study.cal.site.scene_path.display());
    let _ = writeln!(
        s,
        "- replicates: {} ({n_ok} ok, **{failed} failed**, left out of every figure below); seed {}; fingerprint `{:08x}`",
        res.records.len(),
        f.seed,
        study.fingerprint
    );
    let ov: Vec<String> = study
        .overrides
        .iter()
        .map(|(k, v)| format!("`{k} = {v}`"))
        .collect();
    let _ = writeln!(
        s,
        "- twins: outline jitter {} m, volume error {}, overrides only in the twins: {}",
        shortest(study.jitter_m),
        shortest(f.twin.volume_error),
        if ov.is_empty() {
            "none".into()
        } else {
            ov.join(", ")
        }
    );
    let _ = writeln!(
        s,
        "- this run: {} replicates run, {} resumed, {:.1} s on {} threads",
        res.ran, res.resumed, res.wall_s, res.threads
    );
    let _ = writeln!(
        s,
        "- noise: {}",
        match f.noise {
            super::NoiseMode::Likelihood => format!(
                "`likelihood`: each twin's scalar observations drawn from the calibration's stated likelihood: {}{}; the outline jittered as above (not a scalar): this tests the inference",
                likelihood_noise(study),
                if study.cal.file.likelihood.discrepancy
                    == crate::calibrate::file::Discrepancy::Fixed
                {
                    ", each widened by a half-normal(τ) discrepancy drawn per replicate"
                } else {
                    ""
                }
            ),
            super::NoiseMode::Robustness => format!(
                "`robustness`: the twins' noise of `[twin]` (runout sd {} m, front sd {} m, ln-volume sd {}) whatever the calibration states: this tests the calibration against realistic twins, not the inference",
                shortest(f.twin.runout_error_m),
                shortest(f.twin.front_error_m),
                shortest(f.twin.volume_error)
            ),
        }
    );
    write_coverage_table(&mut s, cover, n_ok);
    write_sharpness(&mut s, study, &res.records);
    write_rank_table(&mut s, study, res, cover, n_ok, bins);
    write_failed(&mut s, &res.records);
    s
}

fn write_coverage_table(s: &mut String, cover: &[ParamCoverage], n_ok: usize) {
    let conf = check_conf(cover.len());
    let _ = writeln!(s, "\n## Coverage of the central credible intervals\n");
    let _ = writeln!(
        s,
        "Covered: the truth lies in the posterior's central interval of that level (from all kept draws). Band: the counts a calibrated posterior gives with probability {conf_pct:.2} % (Binomial(n, level), half the rest cut off each side): the {m} checks of this study (each parameter's coverage at {nl} levels and its rank histogram's χ²) share a family-wise error of {fam:.0} % (Bonferroni), so that a calibrated posterior is flagged anywhere at most {fam:.0} % of the time. Below the band the intervals are too narrow (overconfident), above it too wide (underconfident). Wilson: the 95 % interval of the observed coverage.\n",
        conf_pct = conf * 100.0,
        m = family_checks(cover.len()),
        nl = LEVELS.len(),
        fam = FAMILY_ALPHA * 100.0
    );
    let _ = writeln!(
        s,
        "| parameter | level | covered | coverage | family-wise band | Wilson 95 % | verdict |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for c in cover {
        for &a in &LEVELS {
            let k = c.covered(a);
            let (lo, hi) = stats::binomial_band(n_ok, a, conf);
            let (wl, wh) = diagnostics::wilson(
                k as f64 / n_ok.max(1) as f64,
                n_ok as f64,
                diagnostics::z_of_level(0.95),
            );
            let nf = n_ok.max(1) as f64;
            let _ = writeln!(
                s,
                "| `{}` | {:.0} % | {k}/{n_ok} | {:.2} | [{:.2}, {:.2}] | [{wl:.2}, {wh:.2}] | {} |",
                c.name,
                a * 100.0,
                k as f64 / nf,
                lo as f64 / nf,
                hi as f64 / nf,
                Verdict::of(k, n_ok, a, conf).text()
            );
        }
    }
}

fn write_rank_table(
    s: &mut String,
    study: &Study,
    res: &CoverageResult,
    cover: &[ParamCoverage],
    n_ok: usize,
    bins: usize,
) {
    let l = study.file.rank_draws;
    let _ = writeln!(s, "\n## Rank histograms\n");
    let low_ess = res
        .records
        .iter()
        .flat_map(|r| &r.param)
        .filter(|p| p.ess_bulk < p.n_draws as f64)
        .count();
    let short = res
        .records
        .iter()
        .flat_map(|r| &r.param)
        .filter(|p| p.n_draws < l)
        .count();
    let chi2_alpha = FAMILY_ALPHA / family_checks(cover.len()).max(1) as f64;
    let _ = writeln!(
        s,
        "Rank of the truth among L = {l} posterior draws thinned evenly from the kept draws (draw ⌊(j + ½)·n/L⌋, j = 0..L, chains one after the other), so that the ranks are over about as many draws as are independent (Talts et al. 2018). Ranks over fewer draws (a posterior that kept fewer): {short}; parameter-replicates whose bulk ESS is below their L (their ranks may be correlated): {low_ess}. {bins} bins (χ²: at least 5 expected per bin); p < {} (the family-wise share of one check) says the ranks are not uniform.\n",
        shortest(chi2_alpha)
    );
    let _ = writeln!(s, "| parameter | counts per bin | χ² | p | verdict |");
    let _ = writeln!(s, "|---|---|---|---|---|");
    for c in cover {
        let h = stats::histogram(&c.ranks, bins);
        let (x2, p) = stats::chi2_uniform(&h);
        let counts: Vec<String> = h.iter().map(|v| v.to_string()).collect();
        let _ = writeln!(
            s,
            "| `{}` | {} | {x2:.2} | {p:.3} | {} |",
            c.name,
            counts.join(" "),
            if p < chi2_alpha {
                "not uniform"
            } else {
                "consistent with uniform"
            }
        );
    }
    let _ = writeln!(
        s,
        "\n`coverage.png`: the histograms with the {:.0} % band of one bin's count under uniform ranks (Binomial({n_ok}, 1/{bins})), and coverage against the nominal level with its family-wise band.",
        BIN_CONF * 100.0
    );
}

/// The likelihood-mode noise of a study's twins, as coverage.md states it.
fn likelihood_noise(study: &Study) -> String {
    let (f, lk) = (&study.file, &study.cal.file.likelihood);
    let mut parts = vec![
        format!(
            "the runout point ±{} m along the thalweg",
            shortest(lk.runout_sigma_m)
        ),
        format!(
            "ln volume ±{}",
            shortest(lk.volume_sigma.unwrap_or(f.twin.volume_error))
        ),
    ];
    if !f.twin.front_times_s.is_empty() {
        let times: Vec<String> = f
            .twin
            .front_times_s
            .iter()
            .map(|t| format!("{} s", shortest(*t)))
            .collect();
        parts.push(format!(
            "the front at {} ±{} m",
            times.join(", "),
            shortest(lk.front_sigma_m)
        ));
    }
    if !f.twin.points.is_empty() {
        parts.push(format!(
            "{} point(s) with the σ their site states (speed ±{} m/s, arrival ±{} s; 0: not observed)",
            f.twin.points.len(),
            shortest(f.twin.speed_error_m_s),
            shortest(f.twin.arrival_error_s)
        ));
    }
    parts.join(", ")
}

/// Sharpness (posterior over prior 90 % width) and mixing (R̂) per parameter: coverage alone
/// passes a posterior equal to the prior, and chains that did not mix make ranks of nothing.
fn write_sharpness(s: &mut String, study: &Study, records: &[Record]) {
    let _ = writeln!(s, "\n## Sharpness and mixing\n");
    let _ = writeln!(
        s,
        "Width ratio: the posterior's 90 % interval over the prior's, per replicate (`width_ratio` in coverage.csv); 1 means the observations taught nothing, and a posterior equal to the prior covers at every level by construction. Sharp: median at most {SHARP_WIDTH_RATIO}. R̂: replicates whose rank-normalised R̂ exceeds {RHAT_MAX} (chains not mixed; their ranks are of a wrong posterior).\n"
    );
    let _ = writeln!(
        s,
        "| parameter | median width ratio | 10–90 % of replicates | sharp | R̂ > {RHAT_MAX} |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    for (k, p) in study.cal.params.iter().enumerate() {
        let rows: Vec<&super::ParamRecord> = records
            .iter()
            .filter(|r| r.status == Status::Ok)
            .filter_map(|r| r.param.get(k))
            .collect();
        let mut w: Vec<f64> = rows
            .iter()
            .map(|q| q.width_ratio)
            .filter(|v| v.is_finite())
            .collect();
        w.sort_by(f64::total_cmp);
        let q = |f: f64| {
            if w.is_empty() {
                f64::NAN
            } else {
                w[((w.len() - 1) as f64 * f).round() as usize]
            }
        };
        let high_rhat = rows.iter().filter(|q| !(q.rhat <= RHAT_MAX)).count();
        let _ = writeln!(
            s,
            "| `{}` | {:.2} | {:.2}–{:.2} | {} | {high_rhat}/{} |",
            p.name,
            q(0.5),
            q(0.1),
            q(0.9),
            if q(0.5) <= SHARP_WIDTH_RATIO {
                "yes"
            } else {
                "**no**: the posterior is close to the prior"
            },
            rows.len()
        );
    }
}

fn write_failed(s: &mut String, records: &[Record]) {
    let failed: Vec<&Record> = records
        .iter()
        .filter(|r| r.status == Status::Failed)
        .collect();
    if failed.is_empty() {
        return;
    }
    let _ = writeln!(s, "\n## Failed replicates\n");
    for r in failed {
        let _ = writeln!(s, "- {:04}: {}", r.replicate, r.error);
    }
}

/// `coverage.resolved.toml`: the study as resolved (paths absolute), seed, version, run info.
fn resolved(study: &Study, res: &CoverageResult) -> String {
    let mut f = study.file.clone();
    f.replicates = res.records.len();
    let body = toml::to_string(&f).unwrap_or_default();
    format!(
        "# {}\n# resolved coverage study {} (paths absolute); fingerprint {:08x}\n# this run: {} replicates run, {} resumed, {:.1} s on {} threads; outline jitter {} m\n{body}",
        granava_core::VERSION_LINE,
        study.path.display(),
        study.fingerprint,
        res.ran,
        res.resumed,
        res.wall_s,
        res.threads,
        shortest(study.jitter_m)
    )
}
