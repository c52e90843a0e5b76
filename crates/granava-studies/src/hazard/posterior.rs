//! What a posterior is worth to an ensemble, and what it was conditioned on.
//!
//! - **Effective sample size.** Posterior draws are Markov chain draws: autocorrelated, so
//!   their `rows` carry the information of only about ESS independent draws
//!   ([`granava_core::diagnostics::ess_bulk`], [`granava_core::diagnostics::ess_tail`], per parameter over
//!   the chains of the `chain` column). Members beyond it repeat what is known about the
//!   parameters: with n members drawn from a posterior of ESS E, a member average's variance
//!   from the parameters is about σ²(1/n + 1/E) (the sampling of the rows, plus the rows' own
//!   Monte Carlo error), so the effective number of members for the parameter-driven part is
//!   n E/(n + E) ≤ min(n, E) ([`effective_members`]).
//! - **Conditioning.** A posterior holds for the scene it was calibrated on, with every value
//!   not among its columns fixed at that scene's value. An `[[input]]` that varies such a value
//!   mixes draws conditioned on one value with members run at others ([`conditioning`]).
//!
//! `hazard` may not import `calibrate`: the calibration is read here as plain TOML (its `site`
//! and `[[parameter]]` names), from the file `posterior.calibration` names, else from the
//! `calibration.resolved.toml` that `granava calibrate` writes beside `posterior.csv`.

use std::path::{Path, PathBuf};

use super::{EnsembleFile, HazardError, Posterior};
use crate::site;
use granava_core::diagnostics::{ess_bulk, ess_tail};
use granava_files::config;
use granava_files::io::FileError;

/// The resolved calibration `granava calibrate` writes beside `posterior.csv` (the value of
/// `calibrate::RESOLVED_FILE`; tests/hazard_uncertainty.rs checks that they agree).
pub const CALIBRATION_RESOLVED: &str = "calibration.resolved.toml";

/// Bulk and tail ESS of each posterior column, over its chains.
#[derive(Clone, Debug, PartialEq)]
pub struct PosteriorEss {
    /// Chains found in the `chain` column (1 without one).
    pub chains: usize,
    /// Per column of the posterior (its `names`): (bulk ESS, tail ESS); NaN where undefined
    /// (a constant column, chains shorter than 4 draws).
    pub per_param: Vec<(f64, f64)>,
    /// Distinct rows of the posterior: what its draws are worth at most, the bound where no
    /// column has an ESS (a one-row posterior is one draw, however many members use it).
    pub distinct_rows: usize,
}

impl PosteriorEss {
    /// The smallest finite ESS, bulk or tail, of any column: what the rows are worth for the
    /// least well sampled parameter (the tails matter: map edges are where a parameter's tail
    /// takes the flow). None when no column has one.
    pub fn min(&self) -> Option<f64> {
        let bound = self.distinct_rows as f64;
        let finite = self
            .per_param
            .iter()
            .flat_map(|(b, t)| [*b, *t])
            .filter(|e| e.is_finite())
            .reduce(f64::min);
        match finite {
            Some(e) => Some(e.min(bound)),
            None if self.distinct_rows > 0 => Some(bound),
            None => None,
        }
    }
}

/// The ESS of a posterior's columns: draws grouped by `chain` in file order.
pub fn posterior_ess(p: &Posterior) -> PosteriorEss {
    let mut ids: Vec<u64> = p.chain.clone();
    ids.sort_unstable();
    ids.dedup();
    let per_param = (0..p.names.len())
        .map(|c| {
            let chains: Vec<Vec<f64>> = ids
                .iter()
                .map(|id| {
                    p.rows
                        .iter()
                        .zip(&p.chain)
                        .filter(|(_, ch)| *ch == id)
                        .map(|(r, _)| r[c])
                        .collect()
                })
                .collect();
            (ess_bulk(&chains), ess_tail(&chains))
        })
        .collect();
    let mut rows: Vec<Vec<u64>> = p
        .rows
        .iter()
        .map(|r| r.iter().map(|v| v.to_bits()).collect())
        .collect();
    rows.sort_unstable();
    rows.dedup();
    PosteriorEss {
        chains: ids.len(),
        per_param,
        distinct_rows: rows.len(),
    }
}

/// The effective number of members for the parameter-driven part of the uncertainty: n
/// members drawn from draws worth `ess` independent ones, n·E/(n + E) (module docs).
/// The members n whose effective number n·E/(n + E) reaches `target`; None when the posterior's
/// ESS E is not above it (no number of members does).
pub fn members_for_effective(target: f64, ess: Option<f64>) -> Option<f64> {
    match ess {
        None => Some(target.ceil()),
        Some(e) if e > target => Some((target * e / (e - target)).ceil()),
        Some(_) => None,
    }
}

pub fn effective_members(n: f64, ess: f64) -> f64 {
    if !(ess > 0.0) || !ess.is_finite() {
        return n;
    }
    n * ess / (n + ess)
}

/// What the posterior of an ensemble was conditioned on.
#[derive(Clone, Debug, PartialEq)]
pub enum Conditioning {
    /// No calibration file was found (hand-made posterior, or its folder lacks
    /// `calibration.resolved.toml`): nothing can be checked. The text says why.
    Unknown(String),
    Known {
        /// The calibration file read.
        calibration: PathBuf,
        /// The scene the calibration ran on (its site's scene).
        scene: PathBuf,
        /// Inputs of the ensemble that the calibration held fixed.
        mismatches: Vec<Mismatch>,
    },
}

/// An `[[input]]` varying a scene value that the calibration held fixed.
#[derive(Clone, Debug, PartialEq)]
pub struct Mismatch {
    pub input: String,
    /// The value in the calibration's scene (as TOML text), None when the scene leaves it to
    /// its default.
    pub value: Option<String>,
}

impl Conditioning {
    /// One warning per mismatch, naming the input, the value the posterior was conditioned on
    /// and the two ways to make them consistent.
    pub fn warnings(&self) -> Vec<String> {
        let Conditioning::Known {
            calibration,
            scene,
            mismatches,
        } = self
        else {
            return Vec::new();
        };
        mismatches
            .iter()
            .map(|m| {
                let value = match &m.value {
                    Some(v) => format!("{} = {v}", m.input),
                    None => format!("{} at its default", m.input),
                };
                format!(
                    "[[input]] `{inp}` varies a value that the posterior's calibration {cal} held fixed: its draws are conditioned on {value} (the scene {scene}), so members away from that value combine parameters fitted for another one. Make them consistent: free it in the calibration (a [[parameter]] name = \"{inp}\", then the posterior has a column for it), or fix it in the ensemble (drop the [[input]] to keep the scene's value)",
                    inp = m.input,
                    cal = calibration.display(),
                    scene = scene.display(),
                )
            })
            .collect()
    }
}

/// What the posterior of the ensemble file `path` (paths already absolute) was conditioned
/// on, and which of its inputs the calibration held fixed; None without a `[posterior]`.
/// An unreadable calibration named by `posterior.calibration` is an error; a missing or
/// unreadable `calibration.resolved.toml` beside a plain posterior only makes it unknown.
pub fn conditioning(path: &Path, file: &EnsembleFile) -> Result<Option<Conditioning>, HazardError> {
    let Some(post) = &file.posterior else {
        return Ok(None);
    };
    let calib = match &post.calibration {
        Some(c) => c.clone(),
        None => {
            let dir = post.csv.parent().unwrap_or(Path::new("."));
            let r = dir.join(CALIBRATION_RESOLVED);
            if !r.is_file() {
                return Ok(Some(Conditioning::Unknown(format!(
                    "no `posterior.calibration` and no {} beside the posterior",
                    r.display()
                ))));
            }
            r
        }
    };
    let read = read_calibration(&calib);
    let (scene, free, table) = match (read, post.calibration.is_some()) {
        (Ok(x), _) => x,
        (Err(e), true) => {
            return Err(FileError::invalid(path, format!("`posterior.calibration`: {e}")).into());
        }
        (Err(e), false) => return Ok(Some(Conditioning::Unknown(e.to_string()))),
    };
    let mismatches = file
        .inputs
        .iter()
        .filter(|i| !free.contains(&i.name))
        .map(|i| Mismatch {
            input: i.name.clone(),
            value: config::DottedKey::parse(&i.name)
                .ok()
                .and_then(|k| k.get(&table).map(|v| v.to_string())),
        })
        .collect();
    Ok(Some(Conditioning::Known {
        calibration: calib,
        scene,
        mismatches,
    }))
}

/// A calibration's site scene (absolute), its free parameters' names and that scene as a
/// table (every default written out).
fn read_calibration(calib: &Path) -> Result<(PathBuf, Vec<String>, toml::Table), FileError> {
    let (file, _) = config::calibration::read_calibration_file(calib)?;
    let free = file.parameter.iter().map(|p| p.name.clone()).collect();
    let scene = site::read_site_file(&file.site)?.scene;
    let sf = config::read_scene_file(&scene, &[])
        .map_err(|e| FileError::invalid(&scene, format!("the calibration's scene: {e}")))?;
    let table = toml::Table::try_from(&sf)
        .map_err(|e| FileError::invalid(&scene, format!("cannot re-serialise the scene: {e}")))?;
    Ok((scene, free, table))
}

/// The predictive check `granava calibrate` writes beside `posterior.csv` (the value of
/// `calibrate::bayes::ppc::PPC_FILE`; tests/hazard_uncertainty.rs checks that they agree).
pub const PPC_FILE: &str = "ppc.csv";

/// One line per observation that the posterior's calibration could not fit (verdict
/// `outside` in the `ppc.csv` beside the posterior `csv`), naming it and how far it lies
/// beyond what the posterior simulates; empty where every term is consistent or where no
/// check lies beside the posterior (one from elsewhere). A check that cannot be read is an
/// error naming the file.
pub fn misfit(csv: &Path) -> Result<Vec<String>, FileError> {
    let path = csv.parent().unwrap_or(Path::new(".")).join(PPC_FILE);
    if !path.is_file() {
        return Ok(Vec::new());
    }
    let bad = |why: String| FileError::invalid(&path, why);
    let mut r = ::csv::Reader::from_path(&path).map_err(|e| bad(e.to_string()))?;
    let h = r.headers().map_err(|e| bad(e.to_string()))?.clone();
    let col = |n: &str| {
        h.iter()
            .position(|c| c == n)
            .ok_or_else(|| bad(format!("no `{n}` column (rerun the calibration)")))
    };
    let (term, dist, verdict) = (col("term")?, col("distance_sigma")?, col("verdict")?);
    let mut out = Vec::new();
    for rec in r.records() {
        let rec = rec.map_err(|e| bad(e.to_string()))?;
        let get = |i: usize| rec.get(i).unwrap_or("");
        if get(verdict) == "outside" {
            out.push(format!(
                "the {} observation lies {} σ beyond what the posterior simulates",
                get(term),
                get(dist)
                    .parse::<f64>()
                    .map_or("?".into(), |d| format!("{d:.1}"))
            ));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use granava_core::sampling::{item_rng, normal_quantile};
    use granava_files::io;
    use rand::Rng;

    /// A posterior of `chains` AR(1) chains of `n` draws (coefficient `rho`) in one column.
    fn ar1_posterior(chains: usize, n: usize, rho: f64) -> Posterior {
        let mut rows = Vec::new();
        let mut chain = Vec::new();
        for c in 0..chains {
            let mut rng = item_rng(5, c as u64, 0);
            let mut x = 0.0;
            for _ in 0..n {
                let e = normal_quantile(rng.random_range(1e-12..1.0 - 1e-12));
                x = rho * x + (1.0 - rho * rho).sqrt() * e;
                rows.push(vec![0.2 + 0.01 * x]);
                chain.push(c as u64);
            }
        }
        Posterior {
            path: PathBuf::from("posterior.csv"),
            names: vec!["friction.mu".into()],
            rows,
            chain,
            blake3: String::new(),
        }
    }

    #[test]
    fn ess_groups_draws_by_chain() {
        // AR(1): ESS ≈ m n (1 − ρ)/(1 + ρ) = 4·2000·0.1/1.9 ≈ 421 for ρ = 0.9; the estimator's
        // relative sd at this length is ~15 %, so ±40 % holds with a wide margin.
        let e = posterior_ess(&ar1_posterior(4, 2000, 0.9));
        assert_eq!(e.chains, 4);
        let (bulk, tail) = e.per_param[0];
        assert!((bulk / 421.0 - 1.0).abs() < 0.4, "{bulk}");
        assert!(tail > 0.0 && tail < 8000.0 * 0.5, "{tail}");
        // Independent draws: ESS near the number of draws.
        let e = posterior_ess(&ar1_posterior(4, 500, 0.0)).min().unwrap();
        assert!(e > 1000.0, "{e}");
    }

    #[test]
    fn effective_members_is_bounded_by_both_counts() {
        assert!((effective_members(100.0, 100.0) - 50.0).abs() < 1e-12);
        let e = effective_members(1000.0, 40.0);
        assert!(e < 40.0 && e > 38.0, "{e}");
        assert_eq!(effective_members(12.0, f64::NAN), 12.0);
    }

    #[test]
    fn the_bundled_avakot_ensemble_varies_only_what_its_calibration_freed() {
        // The repository root, two folders above this crate's.
        let root = &Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let path = root.join("configs/hazard-avakot.toml");
        let mut file: EnsembleFile = io::read_toml(&path, "ensemble file").unwrap();
        super::super::make_paths_absolute(&path, &mut file);
        let c = conditioning(&path, &file).unwrap().unwrap();
        // μ, ξ and the release thickness are the calibration's: nothing to warn about.
        assert!(c.warnings().is_empty(), "{:?}", c.warnings());
        // An input on a value the calibration held fixed (configs/avakot.toml:
        // material.density_kg_m3 = 200.0) is named, with that value and the calibration.
        file.inputs.push(super::super::InputCfg {
            name: "material.density_kg_m3".into(),
            dist: granava_core::sampling::Dist::Uniform {
                min: 150.0,
                max: 300.0,
            },
        });
        let c = conditioning(&path, &file).unwrap().unwrap();
        let Conditioning::Known { mismatches, .. } = &c else {
            panic!("{c:?}")
        };
        assert_eq!(
            mismatches,
            &[Mismatch {
                input: "material.density_kg_m3".into(),
                value: Some("200.0".into())
            }]
        );
        let w = c.warnings();
        assert!(w[0].contains("material.density_kg_m3 = 200.0"), "{}", w[0]);
        assert!(w[0].contains("calibrate-avakot-twin.toml"), "{}", w[0]);
    }
}
