//! `granava observe`: runs a scene and writes its result as a synthetic observation site (a
//! "twin"), with the outline traced from the simulated cells, optional seeded jitter of its
//! vertices and noise on the deposit volume, and a `truth.toml` of what produced it.

use std::path::{Path, PathBuf};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

use super::file::{
    AffectedBy, AffectedField, FrontPosition, PointObs, Site, SiteFile, ValueSd, VolumeCfg,
    ring_crossing,
};
use super::{DEPOSIT_DEPTH_M, SITE_FILE, SiteError, TRUTH_FILE, TwinNoise};
use granava_core::measure;
use granava_core::scene::Scene;
use granava_core::solver::{self, Observer, Outcome, RunOptions};
use granava_core::terrain::{GridGeom, Polygon, trace_mask};
use granava_files::config::{self, SceneFile};
use granava_files::io::{self, IoError};

/// What `granava observe` asks for.
#[derive(Clone, Debug)]
pub struct TwinRequest<'a> {
    /// The scene file to run.
    pub scene: &'a Path,
    /// The site folder to write.
    pub out: &'a Path,
    /// `--set` overrides of the scene, by dotted name.
    pub overrides: &'a [(String, toml::Value)],
    /// Seed of every random draw.
    pub seed: u64,
    /// Largest random move of an outline vertex (m); 0: the exact cell outline.
    pub outline_jitter_m: f64,
    /// Relative error R of the deposit volume: the sd of ln(volume), the noise a calibration's
    /// `volume_sigma` states: ln V_obs = ln V + R z, z ~ N(0, 1); the site's σ is R × V.
    pub volume_error: Option<f64>,
    /// The sd (m) of the runout point along the thalweg, as a calibration's `runout_sigma_m`
    /// states it: the point is moved to s + σ z along the thalweg (onto the line).
    pub runout_error_m: Option<f64>,
    /// Times (s) at which to observe the front position along the thalweg.
    pub front_times_s: &'a [f64],
    /// The sd (m) of each front position, as a calibration's `front_sigma_m` states it.
    pub front_error_m: Option<f64>,
    /// Points (map coordinates, m) at which to observe the peak speed and the arrival time.
    pub points: &'a [(f64, f64)],
    /// The sd of each point's peak speed (m/s): observed, and stated in the site, only with it.
    pub speed_error_m_s: Option<f64>,
    /// The sd of each point's arrival time (s): observed, and stated, only with it.
    pub arrival_error_s: Option<f64>,
}

/// What a twin holds, for the caller to report.
#[derive(Clone, Debug)]
pub struct TwinReport {
    /// The `site.toml` written.
    pub site_path: PathBuf,
    /// Cells of the affected mask.
    pub affected_cells: usize,
    /// Their area (m²).
    pub affected_area_m2: f64,
    /// Cells of the deposit mask.
    pub deposit_cells: usize,
    /// Volume left on the ground at the end of the run (m³): deposited plus still flowing.
    pub deposited_m3: f64,
    /// The volume written as observed (perturbed when a volume error is asked for).
    pub observed_volume_m3: f64,
    /// Runout along the thalweg (m), when the scene has one.
    pub runout_m: Option<f64>,
    /// The runout written as observed (the point's projection; the runout error applied).
    pub observed_runout_m: Option<f64>,
    /// Centre of the affected cell furthest along the thalweg.
    pub runout_point: Option<(f64, f64)>,
}

/// What the run left, as a twin observes it before any noise.
struct Observed {
    affected_by: AffectedBy,
    /// Affected cells (peak field above the threshold, where the DEM has a value).
    affected: Vec<bool>,
    /// Cells whose final depth exceeds [`DEPOSIT_DEPTH_M`].
    deposit: Vec<bool>,
    affected_cells: usize,
    deposit_cells: usize,
    /// All material on the ground at the end (m³).
    deposited_m3: f64,
    /// The runout written as observed (noise applied) and the simulated one.
    runout_m: Option<f64>,
    true_runout_m: Option<f64>,
    runout_point: Option<(f64, f64)>,
}

/// What `granava observe --from-raster` asks for: a site from a footprint raster (another
/// model's peak field, or a mapped event rasterised), without running the scene.
#[derive(Clone, Debug)]
pub struct RasterSiteRequest<'a> {
    /// The scene the site belongs to (its DEM, thalweg).
    pub scene: &'a Path,
    /// The site folder to write.
    pub out: &'a Path,
    /// The raster (ESRI ASCII or GeoTIFF, any grid in the DEM's CRS).
    pub raster: &'a Path,
    /// Affected where the raster exceeds it (in the raster's unit).
    pub threshold: f64,
    /// The simulated field a calibration compares with the outline, at the same threshold.
    pub field: AffectedField,
}

/// Writes a site into `req.out` from a raster: `affected.geojson` (the DEM cells whose centre
/// lies in a raster cell above the threshold, traced), the runout point (the affected cell
/// furthest along the scene's thalweg, if it has one) and `site.toml` with
/// `[affected_by]` = the field and threshold, so that a calibration against it compares
/// like with like. The site is loaded back before returning.
pub fn site_from_raster(req: &RasterSiteRequest) -> Result<TwinReport, SiteError> {
    let (sf, scene) = config::load_scene(req.scene, &[]).map_err(|e| SiteError::Scene {
        path: req.scene.to_path_buf(),
        source: Box::new(e),
    })?;
    if !(req.threshold.is_finite() && req.threshold > 0.0) {
        return Err(SiteError::Request(format!(
            "--threshold must be a positive number (in the raster's unit), got {}",
            req.threshold
        )));
    }
    let geom = &scene.dem.geom;
    let mask = super::file::raster_mask(req.raster, req.raster, req.threshold, geom)?;
    let affected_cells = mask.iter().filter(|m| **m).count();
    let runout_m = measure::runout_m(&scene, &mask);
    let runout_point = furthest_along_thalweg(&scene, &mask, runout_m);
    let polys = trace_mask(geom, &mask);
    io::write_polygons_geojson(
        &req.out.join("affected.geojson"),
        &polys,
        geom.crs_wkt.as_deref(),
    )?;
    let scene_rel = io::relative_path(req.out, req.scene);
    let raster_abs = std::path::absolute(req.raster).unwrap_or_else(|_| req.raster.to_path_buf());
    let site = SiteFile {
        name: format!(
            "{} (from {})",
            sf.name.clone().unwrap_or_else(|| "scene".into()),
            req.raster
                .file_name()
                .map_or("a raster".into(), |n| n.to_string_lossy().into_owned())
        ),
        scene: PathBuf::from(&scene_rel),
        affected: Some(PathBuf::from("affected.geojson")),
        runout_points: runout_point.iter().map(|&(x, y)| [x, y]).collect(),
        notes: Some(format!(
            "granava observe --from-raster {} --threshold {}: affected where the raster exceeds the threshold",
            raster_abs.display(),
            req.threshold
        )),
        affected_by: AffectedBy {
            field: req.field,
            threshold: req.threshold,
        },
        ..SiteFile::default()
    };
    let body = toml::to_string(&site)
        .map_err(|e| SiteError::Request(format!("cannot write the site file: {e}")))?;
    let head = format!(
        "# Site made by {} from a raster:\n#   granava observe {scene_rel} --from-raster {} --threshold {} --out SITE\n\n",
        granava_core::VERSION_LINE,
        raster_abs.display(),
        req.threshold
    );
    let site_path = req.out.join(SITE_FILE);
    io::write_bytes_atomic(&site_path, format!("{head}{body}").as_bytes())?;
    Site::load(&site_path)?;
    Ok(TwinReport {
        site_path,
        affected_cells,
        affected_area_m2: affected_cells as f64 * geom.cell_area(),
        deposit_cells: 0,
        deposited_m3: 0.0,
        observed_volume_m3: 0.0,
        runout_m,
        observed_runout_m: runout_m,
        runout_point,
    })
}

/// Centre of the masked cell furthest along the thalweg (at `runout`), if any.
fn furthest_along_thalweg(scene: &Scene, mask: &[bool], runout: Option<f64>) -> Option<(f64, f64)> {
    let g = &scene.dem.geom;
    match (&scene.thalweg_s, runout) {
        (Some(s), Some(r)) => s
            .iter()
            .zip(mask)
            .position(|(sv, m)| *m && *sv == r)
            .map(|c| g.center(c % g.ncols, c / g.ncols)),
        _ => None,
    }
}

/// Runs the scene and writes a synthetic twin site into `req.out`: `affected.geojson`,
/// `deposit.geojson` (when anything deposits), `truth.toml` and, last, `site.toml`. The site
/// written is loaded back with [`Site::load`] before returning.
///
/// Affected: peak pressure above the scene's `output.pressure_threshold_kpa`; deposit: final
/// depth above [`DEPOSIT_DEPTH_M`]; deposit volume: all material on the ground at the end
/// (`Budget.deposited_m3 + Budget.flowing_m3`, matching the deposit outline); runout point: the
/// centre of the affected cell furthest along the thalweg.
pub fn make_twin(req: &TwinRequest, obs: &mut dyn Observer) -> Result<TwinReport, SiteError> {
    check_request(req)?;
    let (sf, scene, outcome) = run_scene(req, obs)?;
    let geom = &scene.dem.geom;
    let observed = observe(req, &sf, &scene, &outcome)?;
    let (affected, deposit) = outlines(req, geom, &observed);
    let (value, sigma) = observed_volume(req, observed.deposited_m3);
    let observed = noisy_runout(req, &scene, observed);
    // Everything that can still fail, before the first file is written.
    let fronts = observed_fronts(req, &scene, &outcome)?;
    let points = observed_points(req, &scene, &outcome)?;

    let site_path = req.out.join(SITE_FILE);
    write_outlines(req.out, geom, &affected, &deposit)?;
    let scene_rel = io::relative_path(req.out, req.scene);
    let friction = toml::Value::try_from(&sf.friction)
        .map_err(|e| SiteError::Request(format!("cannot write the friction parameters: {e}")))?;
    let head = site_header(req, &scene_rel, &friction, &observed);
    let mut site = twin_site_file(
        req,
        &sf,
        &scene_rel,
        &observed,
        !deposit.is_empty(),
        value,
        sigma,
    );
    site.front_positions = fronts;
    site.points = points;
    let body = toml::to_string(&site)
        .map_err(|e| SiteError::Request(format!("cannot write {}: {e}", site_path.display())))?;
    let truth = truth_text(
        req, &sf, &scene_rel, friction, &observed, &outcome, value, geom,
    )?;
    io::write_bytes_atomic(&req.out.join(TRUTH_FILE), truth.as_bytes())?;
    io::write_bytes_atomic(&site_path, format!("{head}{body}").as_bytes())?;

    Site::load(&site_path)?;
    Ok(TwinReport {
        site_path,
        affected_cells: observed.affected_cells,
        affected_area_m2: observed.affected_cells as f64 * geom.cell_area(),
        deposit_cells: observed.deposit_cells,
        deposited_m3: observed.deposited_m3,
        observed_volume_m3: value,
        runout_m: observed.true_runout_m,
        observed_runout_m: observed.runout_m,
        runout_point: observed.runout_point,
    })
}

/// The jitter and the volume error are finite and ≥ 0.
fn check_request(req: &TwinRequest) -> Result<(), SiteError> {
    let x = req.outline_jitter_m;
    if !(x.is_finite() && x >= 0.0) {
        return Err(SiteError::Request(format!(
            "--outline-jitter-m must be a distance ≥ 0 m, got {x}"
        )));
    }
    if let Some(r) = req.volume_error
        && !(r.is_finite() && (0.0..=MAX_VOLUME_ERROR).contains(&r))
    {
        return Err(SiteError::Request(format!(
            "--volume-error must be a relative error in [0, {MAX_VOLUME_ERROR}] (a fraction: 0.1 for 10 %, 1 for 100 %), got {r}; it is the sd of the log volume, so beyond {MAX_VOLUME_ERROR} the observed volume would be off by factors of e^{MAX_VOLUME_ERROR} and more"
        )));
    }
    if let Some(r) = req.front_error_m
        && !(r.is_finite() && r >= 0.0)
    {
        return Err(SiteError::Request(format!(
            "--front-error-m must be a distance ≥ 0 m (the sd along the thalweg), got {r}"
        )));
    }
    if let Some(t) = req
        .front_times_s
        .iter()
        .find(|t| !(t.is_finite() && **t >= 0.0))
    {
        return Err(SiteError::Request(format!(
            "--front-times: {t} is not a time ≥ 0 s since release"
        )));
    }
    for (flag, v) in [
        ("--speed-error-m-s", req.speed_error_m_s),
        ("--arrival-error-s", req.arrival_error_s),
    ] {
        if let Some(r) = v
            && !(r.is_finite() && r >= 0.0)
        {
            return Err(SiteError::Request(format!(
                "{flag} must be an sd ≥ 0, got {r}"
            )));
        }
    }
    let point_sd = req.speed_error_m_s > Some(0.0) || req.arrival_error_s > Some(0.0);
    if !req.points.is_empty() && !point_sd {
        return Err(SiteError::Request(
            "--point observes the peak speed with --speed-error-m-s and the arrival time with --arrival-error-s (sd > 0); give at least one".into(),
        ));
    }
    if let Some(r) = req.runout_error_m
        && !(r.is_finite() && r >= 0.0)
    {
        return Err(SiteError::Request(format!(
            "--runout-error-m must be a distance ≥ 0 m (the sd along the thalweg), got {r}"
        )));
    }
    Ok(())
}

/// Loads the scene with the overrides, checks they keep its grid, and runs it.
fn run_scene(
    req: &TwinRequest,
    obs: &mut dyn Observer,
) -> Result<(SceneFile, Scene, Outcome), SiteError> {
    let (sf, scene) = config::load_scene(req.scene, req.overrides)?;
    if !req.overrides.is_empty() {
        // The site file names the scene without overrides: its grid must be the same.
        let (_, plain) = config::load_scene(req.scene, &[])?;
        if !plain.dem.geom.same_grid(&scene.dem.geom) {
            return Err(SiteError::Request(format!(
                "the overrides change the grid of {}; a twin must lie on the scene's own DEM, so put terrain changes into a scene file of their own",
                req.scene.display()
            )));
        }
    }
    let outcome =
        solver::run(&scene, &RunOptions::default(), obs).map_err(|e| SiteError::Solver {
            path: req.scene.to_path_buf(),
            source: e,
        })?;
    Ok((sf, scene, outcome))
}

/// The affected and deposit cells of the run, the volume left on the ground and the runout;
/// an error when nothing was affected.
fn observe(
    req: &TwinRequest,
    sf: &SceneFile,
    scene: &Scene,
    outcome: &Outcome,
) -> Result<Observed, SiteError> {
    let thr = sf.output.pressure_threshold_kpa;
    let affected_by = AffectedBy {
        field: AffectedField::PeakPressureKpa,
        threshold: thr,
    };
    let finite: Vec<bool> = scene.dem.data.iter().map(|z| z.is_finite()).collect();
    let affected: Vec<bool> = affected_by
        .mask(outcome)
        .into_iter()
        .zip(&finite)
        .map(|(a, b)| a && *b)
        .collect();
    let affected_cells = affected.iter().filter(|m| **m).count();
    if affected_cells == 0 {
        return Err(SiteError::Request(format!(
            "{}: no cell's peak pressure exceeds output.pressure_threshold_kpa = {thr} kPa, so the run affected nothing and there is nothing to observe",
            req.scene.display()
        )));
    }
    let deposit: Vec<bool> = outcome
        .final_depth
        .iter()
        .zip(&finite)
        .map(|(h, f)| *h > DEPOSIT_DEPTH_M && *f)
        .collect();
    let deposit_cells = deposit.iter().filter(|m| **m).count();
    // The deposit is all the material left on the ground at the end (what `final_depth` holds
    // and `deposit.geojson` outlines): what the deposition process laid down plus what was
    // still counted as flowing when the run stopped (`Budget.deposited_m3` alone is often a
    // small part of it).
    let deposited_m3 = outcome.budget.deposited_m3 + outcome.budget.flowing_m3;
    let runout_m = measure::runout_m(scene, &affected);
    let runout_point = furthest_along_thalweg(scene, &affected, runout_m);
    Ok(Observed {
        affected_by,
        affected,
        deposit,
        affected_cells,
        deposit_cells,
        deposited_m3,
        runout_m,
        true_runout_m: runout_m,
        runout_point,
    })
}

/// The random stream `k` of a seed. Every random draw comes from the seed, one stream per
/// purpose, so that asking for a volume error does not change the outline and the other way
/// round.
fn stream(seed: u64, k: u64) -> StdRng {
    StdRng::seed_from_u64(seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// The affected and deposit outlines, jittered when asked for (streams 1 and 2).
fn outlines(
    req: &TwinRequest,
    geom: &GridGeom,
    observed: &Observed,
) -> (Vec<Polygon>, Vec<Polygon>) {
    let mut affected = trace_mask(geom, &observed.affected);
    let mut deposit = trace_mask(geom, &observed.deposit);
    let x = req.outline_jitter_m;
    if x > 0.0 {
        jitter(&mut affected, x, geom, &mut stream(req.seed, 1));
        jitter(&mut deposit, x, geom, &mut stream(req.seed, 2));
    }
    (affected, deposit)
}

/// The largest `--volume-error`: an sd of 3 in ln volume is a factor of 20 either way; a value
/// like 100 is a percentage given as a fraction, and would write an observed volume of 0 or ∞.
const MAX_VOLUME_ERROR: f64 = 3.0;

/// The deposit volume written as observed and its σ (m³): with a volume error R > 0 the
/// simulated one times exp(R z) (stream 3; lognormal, as the likelihood's ln-volume term states
/// it, and never negative), σ = R × the observed volume (so that the site's σ/value, the
/// calibration's default `volume_sigma`, is R); else exact with σ 0.
fn observed_volume(req: &TwinRequest, deposited_m3: f64) -> (f64, f64) {
    match req.volume_error {
        Some(r) if r > 0.0 => {
            let z: f64 = StandardNormal.sample(&mut stream(req.seed, 3));
            {
                let v = deposited_m3 * (r * z).exp();
                (v, r * v)
            }
        }
        _ => (deposited_m3, 0.0),
    }
}

/// The front position along the thalweg at each `front_times_s` (the solver's series), each
/// with N(0, σ) added under a front error σ > 0 (stream 5 + k) and kept ≥ 0.
fn observed_fronts(
    req: &TwinRequest,
    scene: &Scene,
    outcome: &Outcome,
) -> Result<Vec<FrontPosition>, SiteError> {
    if req.front_times_s.is_empty() {
        return Ok(Vec::new());
    }
    if scene.thalweg.is_none() {
        return Err(SiteError::Request(format!(
            "--front-times: {} has no thalweg to measure the front along; set output.thalweg in the scene",
            req.scene.display()
        )));
    }
    let sigma = req.front_error_m.unwrap_or(0.0);
    req.front_times_s
        .iter()
        .enumerate()
        .map(|(k, &t_s)| {
            let s = measure::front_at(&outcome.series, t_s);
            if !s.is_finite() {
                return Err(SiteError::Request(format!(
                    "--front-times: the run has no front on the thalweg at {t_s} s (nothing reached the thalweg corridor)"
                )));
            }
            let z: f64 = if sigma > 0.0 {
                StandardNormal.sample(&mut stream(req.seed, 5 + k as u64))
            } else {
                0.0
            };
            Ok(FrontPosition {
                t_s,
                distance_m: (s + sigma * z).max(0.0),
            })
        })
        .collect()
}

/// The `[[point]]`s: at each requested point (named p1, p2, …) its cell's peak speed and
/// arrival time, each with N(0, σ) added (streams 20 + 2k and 21 + 2k) and kept ≥ 0, and the σ
/// stated beside it. A point observation needs a σ > 0 (an exact one would claim a precision
/// no record has); a point the flow never reaches has no arrival time.
fn observed_points(
    req: &TwinRequest,
    scene: &Scene,
    outcome: &Outcome,
) -> Result<Vec<PointObs>, SiteError> {
    if req.points.is_empty() {
        return Ok(Vec::new());
    }
    let (speed, arrival) = (
        req.speed_error_m_s.filter(|s| *s > 0.0),
        req.arrival_error_s.filter(|s| *s > 0.0),
    );
    if speed.is_none() && arrival.is_none() {
        return Err(SiteError::Request(
            "--point observes the peak speed with --speed-error-m-s and the arrival time with --arrival-error-s (sd > 0); give at least one".into(),
        ));
    }
    let g = &scene.dem.geom;
    let draw = |stream_k: u64, v: f64, s: f64| -> f64 {
        let z: f64 = StandardNormal.sample(&mut stream(req.seed, stream_k));
        (v + s * z).max(0.0)
    };
    req.points
        .iter()
        .enumerate()
        .map(|(k, &(x, y))| {
            let Some((i, j)) = g.cell_of(x, y) else {
                return Err(SiteError::Request(format!(
                    "--point {x},{y} lies outside the DEM of {} (x {:.1}..{:.1}, y {:.1}..{:.1})",
                    req.scene.display(),
                    g.x_min,
                    g.x_max(),
                    g.y_min,
                    g.y_max()
                )));
            };
            let c = g.idx(i, j);
            let k = k as u64;
            let (u, t) = (outcome.peak_speed[c], outcome.arrival_s[c]);
            Ok(PointObs {
                name: format!("p{}", k + 1),
                x,
                y,
                peak_speed_m_s: speed.map(|s| ValueSd {
                    value: draw(20 + 2 * k, u, s),
                    sigma: s,
                }),
                arrival_time_s: arrival.filter(|_| t.is_finite()).map(|s| ValueSd {
                    value: draw(21 + 2 * k, t, s),
                    sigma: s,
                }),
            })
        })
        .collect()
}

/// The runout point moved along the thalweg by N(0, σ) with a runout error σ > 0 (stream 4),
/// onto the line, so that the observed runout (its projection) is the simulated one plus the
/// noise; unchanged otherwise.
fn noisy_runout(req: &TwinRequest, scene: &Scene, mut observed: Observed) -> Observed {
    let (Some(sigma), Some(line), Some(s)) = (
        req.runout_error_m,
        scene.thalweg.as_ref(),
        observed.runout_m,
    ) else {
        return observed;
    };
    if sigma <= 0.0 {
        return observed;
    }
    let z: f64 = StandardNormal.sample(&mut stream(req.seed, 4));
    let s_obs = (s + sigma * z).clamp(0.0, line.length());
    if let Some(p) = line.point_at(s_obs) {
        observed.runout_point = Some(p);
        observed.runout_m = Some(s_obs);
    }
    observed
}

/// Creates the site folder, removes a stale `site.toml` and `deposit.geojson` (so that a failed
/// or deposit-free twin leaves no old site behind) and writes the outlines.
fn write_outlines(
    out: &Path,
    geom: &GridGeom,
    affected: &[Polygon],
    deposit: &[Polygon],
) -> Result<(), SiteError> {
    std::fs::create_dir_all(out).map_err(|e| IoError::Io {
        path: out.to_path_buf(),
        action: "create the site folder",
        source: e,
    })?;
    for stale in [out.join(SITE_FILE), out.join("deposit.geojson")] {
        if stale.exists() {
            std::fs::remove_file(&stale).map_err(|e| IoError::Io {
                path: stale.clone(),
                action: "remove the old file",
                source: e,
            })?;
        }
    }
    let crs = geom.crs_wkt.as_deref();
    io::write_polygons_geojson(&out.join("affected.geojson"), affected, crs)?;
    if !deposit.is_empty() {
        io::write_polygons_geojson(&out.join("deposit.geojson"), deposit, crs)?;
    }
    Ok(())
}

/// The front options of the command line, as given.
fn fronts_text(req: &TwinRequest) -> String {
    if req.front_times_s.is_empty() {
        return String::new();
    }
    let times: Vec<String> = req.front_times_s.iter().map(|t| t.to_string()).collect();
    format!(
        " --front-times {}{}",
        times.join(","),
        req.front_error_m
            .map_or(String::new(), |r| format!(" --front-error-m {r}"))
    )
}

/// The point options of the command line, as given.
fn points_text(req: &TwinRequest) -> String {
    let mut s: String = req
        .points
        .iter()
        .map(|(x, y)| format!(" --point {x},{y}"))
        .collect();
    if !req.points.is_empty() {
        if let Some(e) = req.speed_error_m_s {
            s.push_str(&format!(" --speed-error-m-s {e}"));
        }
        if let Some(e) = req.arrival_error_s {
            s.push_str(&format!(" --arrival-error-s {e}"));
        }
    }
    s
}

/// The overrides as `key=value`, in the order given.
fn override_texts(req: &TwinRequest) -> Vec<String> {
    req.overrides
        .iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect()
}

/// The comment block at the top of `site.toml`: how the twin was made, the parameters and
/// overrides that produced it, and what it counts.
fn site_header(
    req: &TwinRequest,
    scene_rel: &str,
    friction: &toml::Value,
    observed: &Observed,
) -> String {
    let x = req.outline_jitter_m;
    let mut params = Vec::new();
    flatten("friction", friction, &mut params);
    let set_text = override_texts(req);
    let mut head = String::new();
    head.push_str(&format!(
        "# Synthetic twin of the scene {scene_rel}, made by {}:\n",
        granava_core::VERSION_LINE
    ));
    head.push_str(&format!(
        "#   granava observe SCENE --out SITE --seed {}{}{}{}{}{}{}\n",
        req.seed,
        if x > 0.0 {
            format!(" --outline-jitter-m {x}")
        } else {
            String::new()
        },
        req.volume_error
            .map_or(String::new(), |r| format!(" --volume-error {r}")),
        req.runout_error_m
            .map_or(String::new(), |r| format!(" --runout-error-m {r}")),
        fronts_text(req),
        points_text(req),
        set_text
            .iter()
            .map(|s| format!(" --set {s}"))
            .collect::<String>()
    ));
    head.push_str(
        "# Parameters that produced it (the scene's resolved values, overrides applied):\n",
    );
    for (k, v) in &params {
        head.push_str(&format!("#   {k} = {v}\n"));
    }
    if set_text.is_empty() {
        head.push_str("# Overrides: none (the scene's own parameters).\n");
    } else {
        head.push_str("# Overrides:\n");
        for s in &set_text {
            head.push_str(&format!("#   {s}\n"));
        }
    }
    let (thr, affected_cells, deposit_cells, deposited) = (
        observed.affected_by.threshold,
        observed.affected_cells,
        observed.deposit_cells,
        observed.deposited_m3,
    );
    head.push_str(&format!(
        "# Truth (for checking a calibration): {TRUTH_FILE}. Affected: peak pressure > {thr} kPa \
         ({affected_cells} cells); deposit: final depth > {DEPOSIT_DEPTH_M} m ({deposit_cells} cells); \
         simulated deposit volume (deposited + flowing at the end) {deposited:.6e} m³.\n\n"
    ));
    head
}

/// The twin's site file: the outlines written, the runout point, the observed volume.
fn twin_site_file(
    req: &TwinRequest,
    sf: &SceneFile,
    scene_rel: &str,
    observed: &Observed,
    has_deposit: bool,
    value_m3: f64,
    sigma_m3: f64,
) -> SiteFile {
    let scene_name = sf.name.clone().unwrap_or_else(|| {
        req.scene
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scene".into())
    });
    SiteFile {
        name: format!("{scene_name} (synthetic twin)"),
        scene: PathBuf::from(scene_rel),
        affected: Some(PathBuf::from("affected.geojson")),
        affected_raster: None,
        affected_threshold: None,
        deposit: has_deposit.then(|| PathBuf::from("deposit.geojson")),
        domain: None,
        runout_points: observed.runout_point.iter().map(|&(x, y)| [x, y]).collect(),
        notes: Some(format!(
            "synthetic twin: granava observe, seed {}, outline jitter {} m, volume error {}, runout error {}",
            req.seed,
            req.outline_jitter_m,
            req.volume_error.map_or("none".into(), |r| format!("{r}")),
            req.runout_error_m
                .map_or("none".into(), |r| format!("{r} m"))
        )),
        deposit_volume: Some(VolumeCfg {
            value_m3: Some(value_m3),
            sigma_m3: Some(sigma_m3),
            min_m3: None,
            max_m3: None,
        }),
        affected_by: observed.affected_by,
        front_positions: Vec::new(),
        flow_volumes: Vec::new(),
        points: Vec::new(),
    }
}

/// `truth.toml`: what produced the twin (scene, seed, noise, overrides, resolved friction, the
/// release and, for the granular law, the snow, erosion and deposition settings) and what the
/// run gave, for tests of calibration.
#[allow(clippy::too_many_arguments)]
fn truth_text(
    req: &TwinRequest,
    sf: &SceneFile,
    scene_rel: &str,
    friction: toml::Value,
    observed: &Observed,
    outcome: &Outcome,
    observed_volume_m3: f64,
    geom: &GridGeom,
) -> Result<String, SiteError> {
    let mut truth = toml::Table::new();
    truth.insert("scene".into(), scene_rel.into());
    truth.insert(
        "seed".into(),
        match i64::try_from(req.seed) {
            Ok(s) => toml::Value::Integer(s),
            // TOML integers are i64; a larger seed is kept exactly as text.
            Err(_) => toml::Value::String(req.seed.to_string()),
        },
    );
    truth.insert(
        "noise".into(),
        toml::Value::try_from(TwinNoise::of(req))
            .map_err(|e| SiteError::Request(format!("cannot write the noise: {e}")))?,
    );
    let mut ov = toml::Table::new();
    for (k, v) in req.overrides {
        ov.insert(k.clone(), v.clone());
    }
    truth.insert("overrides".into(), toml::Value::Table(ov));
    let granular = friction.get("law").and_then(|l| l.as_str()) == Some("granular");
    truth.insert("friction".into(), friction);
    let table = |what: &str, v: Result<toml::Value, toml::ser::Error>| {
        v.map_err(|e| SiteError::Request(format!("cannot write the {what} settings: {e}")))
    };
    if let Some(t) = sf.release.thickness_m {
        let mut release = toml::Table::new();
        release.insert("thickness_m".into(), t.into());
        truth.insert("release".into(), toml::Value::Table(release));
    }
    if granular {
        truth.insert(
            "snow".into(),
            table("snow", toml::Value::try_from(&sf.snow))?,
        );
        truth.insert(
            "erosion".into(),
            table("erosion", toml::Value::try_from(&sf.erosion))?,
        );
        truth.insert(
            "deposition".into(),
            table("deposition", toml::Value::try_from(&sf.deposition))?,
        );
    }
    let mut oc = toml::Table::new();
    oc.insert("deposit_volume_m3".into(), observed.deposited_m3.into());
    oc.insert("deposited_m3".into(), outcome.budget.deposited_m3.into());
    oc.insert("flowing_at_end_m3".into(), outcome.budget.flowing_m3.into());
    oc.insert(
        "stop_reason".into(),
        format!("{:?}", outcome.stop_reason).into(),
    );
    oc.insert("observed_volume_m3".into(), observed_volume_m3.into());
    let affected_cells = observed.affected_cells;
    oc.insert("affected_cells".into(), (affected_cells as i64).into());
    oc.insert(
        "affected_area_m2".into(),
        (affected_cells as f64 * geom.cell_area()).into(),
    );
    oc.insert(
        "deposit_cells".into(),
        (observed.deposit_cells as i64).into(),
    );
    if let Some(r) = observed.runout_m {
        oc.insert("runout_m".into(), r.into());
    }
    if let Some(r) = observed.true_runout_m {
        oc.insert("simulated_runout_m".into(), r.into());
    }
    truth.insert("outcome".into(), toml::Value::Table(oc));
    Ok(format!(
        "# The truth behind the synthetic twin in this folder: the overrides applied to the scene \
         and the resolved friction parameters of the run, for tests of calibration.\n{}",
        toml::to_string(&truth)
            .map_err(|e| SiteError::Request(format!("cannot write {TRUTH_FILE}: {e}")))?
    ))
}

/// Flattens a TOML value into `prefix.key = value` lines.
fn flatten(prefix: &str, v: &toml::Value, out: &mut Vec<(String, String)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                flatten(&format!("{prefix}.{k}"), x, out);
            }
        }
        other => out.push((prefix.to_string(), other.to_string())),
    }
}

/// Moves every vertex by a random offset of up to `r_max` m (uniform over the disc), kept in
/// the DEM extent. A ring whose draw would cross itself is drawn again (up to 50 times, the
/// last ten with a shrinking radius); it stays as it was if none works.
fn jitter(polys: &mut [Polygon], r_max: f64, geom: &GridGeom, rng: &mut StdRng) {
    for p in polys {
        for ring in &mut p.rings {
            let orig = ring.clone();
            for attempt in 0..50 {
                let r = if attempt < 40 {
                    r_max
                } else {
                    r_max * 0.5f64.powi(attempt - 39)
                };
                let cand: Vec<(f64, f64)> = orig
                    .iter()
                    .map(|&(x, y)| {
                        let th = std::f64::consts::TAU * rng.random::<f64>();
                        let rr = r * rng.random::<f64>().sqrt();
                        (
                            (x + rr * th.cos()).clamp(geom.x_min, geom.x_max()),
                            (y + rr * th.sin()).clamp(geom.y_min, geom.y_max()),
                        )
                    })
                    .collect();
                let area = Polygon {
                    rings: vec![cand.clone()],
                }
                .area();
                if area > 0.0 && ring_crossing(&cand).is_none() {
                    *ring = cand;
                    break;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use granava_core::terrain::rasterize;

    /// Masks from a small linear congruential generator: blobs, holes, diagonal contacts.
    fn masks() -> Vec<(GridGeom, Vec<bool>)> {
        let mut out = Vec::new();
        let mut s: u64 = 12345;
        for k in 0..60 {
            let (nc, nr) = (3 + k % 9, 2 + (k * 7) % 11);
            let g = GridGeom::new(nc, nr, 1000.0 + k as f64, -50.0, 2.5);
            let m = (0..nc * nr)
                .map(|_| {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (s >> 33) % 100 < 45 + (k as u64 % 3) * 10
                })
                .collect();
            out.push((g, m));
        }
        // A ring with a hole, closed only diagonally at one corner, and an island in a hole.
        let g = GridGeom::new(5, 5, 0.0, 0.0, 1.0);
        #[rustfmt::skip]
        let m = [
            1, 1, 1, 1, 0,
            1, 0, 0, 1, 0,
            1, 0, 1, 0, 1,
            1, 0, 0, 1, 0,
            1, 1, 1, 1, 0,
        ];
        out.push((g, m.iter().map(|v| *v == 1).collect()));
        let g = GridGeom::new(2, 2, 0.0, 0.0, 1.0);
        out.push((g, vec![true, false, false, true]));
        out
    }

    #[test]
    fn traced_outline_rasterises_back_to_the_mask() {
        for (g, m) in masks() {
            let polys = trace_mask(&g, &m);
            assert_eq!(rasterize(&g, &polys), m, "{g:?}");
            for p in &polys {
                for r in &p.rings {
                    assert!(ring_crossing(r).is_none(), "{r:?}");
                }
            }
        }
    }

    #[test]
    fn square_with_hole() {
        let g = GridGeom::new(3, 3, 0.0, 0.0, 1.0);
        let mut m = vec![true; 9];
        m[4] = false;
        let p = trace_mask(&g, &m);
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].rings.len(), 2);
        assert_eq!(p[0].rings[0].len(), 4);
        assert!((p[0].area() - 8.0).abs() < 1e-12);
    }

    #[test]
    fn relative_paths() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("observations/x");
        std::fs::create_dir_all(&a).unwrap();
        std::fs::create_dir_all(d.path().join("configs")).unwrap();
        let s = d.path().join("configs/s.toml");
        std::fs::write(&s, "").unwrap();
        assert_eq!(io::relative_path(&a, &s), "../../configs/s.toml");
    }
}
