//! [`Calibration::load`]: reads a calibration file, loads its site and checks every parameter
//! against the site's scene, in named steps, in the order their errors are reported.

use std::path::Path;

use super::file::{CalibFile, Method, ParameterCfg};
use super::problem::{Calibration, Parameter, Prior};
use super::{CalibError, invalid};
use crate::site::{Site, Volume};
use granava_core::metrics::{self, Objective, SoftThreshold, VolumeRange};
use granava_core::scene::Scene;
use granava_files::config;

/// What the site observes, in the terms the evaluation measures.
struct Observed {
    mask: Option<Vec<bool>>,
    runout_m: Option<f64>,
    volume: Option<VolumeRange>,
}

impl Calibration {
    /// Reads and checks a calibration file.
    pub fn load(path: &Path) -> Result<Self, CalibError> {
        Self::load_with_site(path, None)
    }

    /// Reads and checks a calibration file with its `site` replaced by `site` when given
    /// (relative to the working directory, not to the file): `granava coverage` calibrates
    /// the same file against one synthetic twin per replicate.
    pub fn load_with_site(path: &Path, site: Option<&Path>) -> Result<Self, CalibError> {
        let (mut file, has_optimiser) = read_file(path)?;
        if let Some(s) = site {
            file.site = config::abs(Path::new("."), s);
        }
        let (site, scene_file, scene) = load_site(path, &mut file)?;
        check_optimiser(path, &file)?;
        // The scene read once: every check of a parameter and every evaluation is a variant.
        let base = config::SceneBase::new(&site.scene_path, scene_file, scene, Vec::new())?;
        let params = check_parameters(path, &file, &base)?;
        let obs = observed(&site, &base.scene);
        if !has_optimiser && file.bayes.is_some() {
            drop_unobserved_terms(&mut file.objective, &obs);
        }
        if let Some(b) = &file.bayes {
            b.validate(params.len()).map_err(|e| invalid(path, e.0))?;
            file.likelihood.validate().map_err(|e| invalid(path, e.0))?;
        }
        check_memory(path, &file, params.len(), has_optimiser)?;
        check_objective_terms(path, &file.objective, &obs)?;
        let soft = SoftThreshold {
            threshold: site.affected_by.threshold,
            width: file.soft.width,
            scale: file.soft.scale,
        };
        soft.validate()
            .map_err(|e| invalid(path, format!("`soft`: {e}")))?;
        let inputs = site_inputs(&site, &base)?;
        let cal = Self {
            path: path.to_path_buf(),
            file,
            params,
            soft,
            obs_mask: obs.mask,
            obs_runout_m: obs.runout_m,
            obs_volume: obs.volume,
            has_optimiser,
            terrain: std::sync::Arc::new(granava_core::solver::Terrain::new(&base.scene.dem)),
            base,
            inputs,
            site,
        };
        check_terms(&cal)?;
        Ok(cal)
    }
}

/// Every name in `likelihood.terms` is a term the site observes.
fn check_terms(cal: &Calibration) -> Result<(), CalibError> {
    let Some(keep) = &cal.file.likelihood.terms else {
        return Ok(());
    };
    let have: Vec<String> = super::bayes::likelihood::site_terms(cal)
        .into_iter()
        .map(|t| t.name)
        .collect();
    match keep.iter().find(|k| !have.contains(k)) {
        Some(k) => Err(invalid(
            &cal.path,
            format!(
                "`likelihood.terms` names \"{k}\", which the site {} does not observe; it has: {}",
                cal.site.path.display(),
                have.join(", ")
            ),
        )),
        None => Ok(()),
    }
}

/// The scene's input files, then the site file and the observation layers it names.
fn site_inputs(
    site: &Site,
    base: &config::SceneBase,
) -> Result<Vec<config::InputDigest>, CalibError> {
    let mut v = base.inputs.clone();
    let dir = site.path.parent().unwrap_or(Path::new("."));
    let mut files = vec![("site", site.path.clone())];
    for (k, f) in [
        ("site.affected", &site.file.affected),
        ("site.deposit", &site.file.deposit),
        ("site.domain", &site.file.domain),
    ] {
        if let Some(f) = f {
            files.push((k, config::abs(dir, f)));
        }
    }
    for (k, f) in files {
        v.push(config::InputDigest::of(k, &f)?);
    }
    Ok(v)
}

/// Refuses settings whose simulations' records, emulators, chains or Sobol samples would
/// exceed the memory budget, naming the key that sizes each.
fn check_memory(
    path: &Path,
    file: &CalibFile,
    n: usize,
    has_optimiser: bool,
) -> Result<(), CalibError> {
    use granava_files::io::budget::{check, product};
    let n = n as u64;
    // An evaluation's record: its values, metrics, phase and reason.
    let per_eval = 8 * n + 512;
    let opt = if has_optimiser || file.bayes.is_none() {
        file.optimiser.max_evaluations as u64
    } else {
        0
    };
    let fail = |e: granava_files::io::BudgetError| invalid(path, e.to_string());
    check(
        format!("{opt} optimiser evaluations"),
        product(&[opt, per_eval]),
        "lower `optimiser.max_evaluations` (or --max-evaluations)",
    )
    .map_err(fail)?;
    let Some(b) = &file.bayes else { return Ok(()) };
    // Each likelihood term's Gaussian process holds a few n × n matrices of its design.
    let design = (b.design as u64)
        .saturating_add(b.active as u64)
        .saturating_add(opt);
    check(
        format!("emulators on {design} design simulations"),
        product(&[design, design, 8 * 3 * 4]),
        "lower `bayes.design` and `bayes.active` (a few hundred simulations are plenty for an emulator)",
    )
    .map_err(fail)?;
    check(
        format!("{} chains of {} MCMC steps", b.chains, b.steps),
        product(&[b.chains as u64, b.steps as u64, 8 * (n + 2)]),
        "lower `bayes.chains` or `bayes.steps`",
    )
    .map_err(fail)?;
    check(
        format!("{} Sobol base samples", b.sobol_samples),
        product(&[b.sobol_samples as u64, 2 * n + 2, 8 * n.max(1)]),
        "lower `bayes.sobol_samples`",
    )
    .map_err(fail)?;
    Ok(())
}

/// The parsed file, and whether it has an `[optimiser]` section (the parsed one always has
/// its defaults, so only the text can tell).
fn read_file(path: &Path) -> Result<(CalibFile, bool), CalibError> {
    Ok(config::calibration::read_calibration_file(path)?)
}

/// Loads the site (its path absolute) with its scene.
fn load_site(
    path: &Path,
    file: &mut CalibFile,
) -> Result<(Site, config::SceneFile, Scene), CalibError> {
    if !file.site.is_file() {
        return Err(invalid(
            path,
            format!(
                "`site`: {} is not a file; give the path of a site.toml (relative to this file)",
                file.site.display()
            ),
        ));
    }
    Site::load_with_scene(&file.site).map_err(|e| CalibError::Site {
        path: path.to_path_buf(),
        source: Box::new(e),
    })
}

/// The optimiser's settings and the objective's weights.
fn check_optimiser(path: &Path, file: &CalibFile) -> Result<(), CalibError> {
    let o = &file.optimiser;
    if file.parameter.is_empty() {
        return Err(invalid(
            path,
            "no free parameter: add at least one [[parameter]] with name, min and max",
        ));
    }
    let least = o.first_step(file.parameter.len());
    if o.method == Method::ParticleSwarm && o.particles < 2 {
        return Err(invalid(
            path,
            format!(
                "`optimiser.particles` must be at least 2, got {}",
                o.particles
            ),
        ));
    }
    if o.max_evaluations < least.max(1) {
        return Err(invalid(
            path,
            format!(
                "`optimiser.max_evaluations` = {} is too small: the first {} need {least} simulations",
                o.max_evaluations,
                match o.method {
                    Method::NelderMead => "simplex",
                    Method::ParticleSwarm => "swarm",
                }
            ),
        ));
    }
    if !(o.tolerance.is_finite() && o.tolerance >= 0.0) {
        return Err(invalid(
            path,
            format!(
                "`optimiser.tolerance` must be a finite number ≥ 0, got {}",
                o.tolerance
            ),
        ));
    }
    file.objective
        .validate()
        .map_err(|e| invalid(path, e.to_string()))
}

/// Every `[[parameter]]`: its name, bounds and start, its bounds tried on the scene, its prior.
fn check_parameters(
    path: &Path,
    file: &CalibFile,
    base: &config::SceneBase,
) -> Result<Vec<Parameter>, CalibError> {
    let mut params: Vec<Parameter> = Vec::with_capacity(file.parameter.len());
    for (k, p) in file.parameter.iter().enumerate() {
        let key = format!("parameter[{k}] `{}`", p.name);
        config::DottedKey::parse(&p.name)
            .map_err(|e| invalid(path, format!("parameter[{k}]: `name` = {e}")))?;
        if params.iter().any(|q| q.name == p.name) {
            return Err(invalid(path, format!("{key} is given twice")));
        }
        let start = check_bounds(path, &key, p)?;
        check_in_scene(path, &key, p, base)?;
        let prior = Prior::new(p.prior, p.min, p.max)
            .map_err(|e| invalid(path, format!("{key}: `prior`: {e}")))?;
        params.push(Parameter {
            name: p.name.clone(),
            min: p.min,
            max: p.max,
            start,
            prior,
        });
    }
    Ok(params)
}

/// Checks a parameter's bounds and start; returns the start (default the middle).
fn check_bounds(path: &Path, key: &str, p: &ParameterCfg) -> Result<f64, CalibError> {
    if !(p.min.is_finite() && p.max.is_finite()) {
        return Err(invalid(
            path,
            format!(
                "{key}: bounds must be finite numbers, got min = {}, max = {}",
                p.min, p.max
            ),
        ));
    }
    if !(p.min < p.max) {
        return Err(invalid(
            path,
            format!(
                "{key}: min must be less than max, got min = {}, max = {}",
                p.min, p.max
            ),
        ));
    }
    let start = p.start.unwrap_or(0.5 * (p.min + p.max));
    if !(start.is_finite() && start >= p.min && start <= p.max) {
        return Err(invalid(
            path,
            format!(
                "{key}: start = {start} must lie within [min, max] = [{}, {}]",
                p.min, p.max
            ),
        ));
    }
    Ok(start)
}

/// The name must exist in the scene and take a number; each bound must be a value the scene
/// accepts and must keep the scene's grid (the observations lie on it).
fn check_in_scene(
    path: &Path,
    key: &str,
    p: &ParameterCfg,
    base: &config::SceneBase,
) -> Result<(), CalibError> {
    for (which, v) in [("min", p.min), ("max", p.max)] {
        let ov = [(p.name.clone(), toml::Value::Float(v))];
        let sf = base.variant_file(&ov).map_err(|e| {
            invalid(
                path,
                format!(
                    "{key}: the scene does not accept this parameter (is the name right, and is it a number?): {e}"
                ),
            )
        })?;
        let sc = base.variant_scene(&sf, &ov).map_err(|e| {
            invalid(
                path,
                format!(
                    "{key}: {which} = {v} is outside the physical range the scene accepts: {e}"
                ),
            )
        })?;
        if !sc.dem.geom.same_grid(&base.scene.dem.geom) {
            return Err(invalid(
                path,
                format!(
                    "{key}: {which} = {v} changes the scene's grid; the site's observations lie on the scene's own grid, so terrain values cannot be calibrated"
                ),
            ));
        }
    }
    Ok(())
}

/// The site's observations: the outline as a mask, the runout along the thalweg (the furthest
/// projected runout point) and the deposit volume as a range.
fn observed(site: &Site, scene: &Scene) -> Observed {
    let runout_m = match &scene.thalweg {
        Some(line) => site
            .runout_points
            .iter()
            .filter_map(|&(x, y)| metrics::project_runout_point(line, x, y))
            .map(|p| p.s_m)
            .reduce(f64::max),
        None => None,
    };
    let volume = match site.deposit_volume {
        None => None,
        Some(Volume::Range { min_m3, max_m3 }) => VolumeRange::new(min_m3, max_m3).ok(),
        Some(Volume::Value { value_m3, sigma_m3 }) => {
            let lo = (value_m3 - sigma_m3).max(value_m3 * 1e-3);
            VolumeRange::new(lo, value_m3 + sigma_m3).ok()
        }
    };
    Observed {
        mask: site.affected_mask(),
        runout_m,
        volume,
    }
}

/// Bayesian calibration alone: the objective only fills the trace's `objective` column, so
/// the terms the site does not observe are left out of it.
fn drop_unobserved_terms(obj: &mut Objective, obs: &Observed) {
    if obs.mask.is_none() {
        obj.area = 0.0;
        obj.d2pc = 0.0;
    }
    if obs.runout_m.is_none() {
        obj.runout = 0.0;
    }
    if obs.volume.is_none() {
        obj.volume = 0.0;
    }
}

/// Every weighted term of the objective needs its observation.
fn check_objective_terms(path: &Path, obj: &Objective, obs: &Observed) -> Result<(), CalibError> {
    if (obj.area > 0.0 || obj.d2pc > 0.0) && obs.mask.is_none() {
        return Err(invalid(
            path,
            "`objective.area` (or `d2pc`) is weighted but the site has no `affected` outline; set `objective.area = 0.0` and `objective.d2pc = 0.0`",
        ));
    }
    if obj.runout > 0.0 && obs.runout_m.is_none() {
        return Err(invalid(
            path,
            "`objective.runout` is weighted but the site has no runout point on a thalweg (`runout_points`, and a thalweg in the scene); set `objective.runout = 0.0`",
        ));
    }
    if obj.volume > 0.0 && obs.volume.is_none() {
        return Err(invalid(
            path,
            "`objective.volume` is weighted but the site has no usable `deposit_volume`; set `objective.volume = 0.0`",
        ));
    }
    Ok(())
}
