//! `granava evaluate MAP SITE`: a probability map of `granava hazard` scored against the
//! observed affected outline of a site, as the ROC curve at every level of the map and its
//! AUROC, each with the interval of the members' Monte Carlo error ([`granava_core::metrics::roc`]).
//!
//! - **The map** is a `prob_<field>_gt_<v>.tif` (or `.asc`): fractions k/N of the N
//!   successful members, NODATA outside the scene's DEM. N is counted in the `members.csv`
//!   beside it (rows with `status` = `ok`; failed members are not in the map's counts), or
//!   given (`--members N`), and every value of the map must be a level k/N.
//! - **The outline** is the site's `affected` polygons (or its `affected_raster` traced into
//!   polygons, as [`Site::load`] does), rasterised on the map's grid by
//!   [`granava_core::terrain::rasterize`], cell centre inside, as the calibration's CSI counts it.
//! - **The domain** is the map's valid cells (not NODATA), and of them only those inside the
//!   site's `domain` polygons when the site file names any; observed-unaffected cells are the
//!   domain's cells outside the outline. Its size changes FPR (more far-away p = 0 cells
//!   lower it) and so the AUROC: compare maps on one domain.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::HazardError;
use crate::site::{SITE_FILE, Site};
use granava_core::metrics::roc::{self, LevelCounts, RocBand, RocPoint};
use granava_core::numfmt::shortest;
use granava_core::terrain::{GridGeom, Raster, rasterize};
use granava_files::io::{self, FileError};
use granava_files::plot;

/// The curve's table.
pub const ROC_CSV: &str = "roc.csv";
/// AUROC, its interval and what they were computed from.
pub const EVALUATE_JSON: &str = "evaluate.json";
/// The curve with its band and the diagonal.
pub const ROC_PNG: &str = "roc.png";
/// The members' table beside a map, where N is counted.
pub const MEMBERS_CSV: &str = "members.csv";
/// Bootstrap replicates unless `--replicates` says otherwise: the 5th and 95th percentiles
/// of 1000 replicates move by about 0.1 of the interval's half-width from seed to seed.
pub const DEFAULT_REPLICATES: usize = 1000;
/// The bootstrap's seed unless `--seed` says otherwise.
pub const DEFAULT_SEED: u64 = 1;

/// What to score and how.
#[derive(Clone, Debug)]
pub struct EvaluateRequest<'a> {
    /// A probability raster written by `granava hazard`.
    pub map: &'a Path,
    /// A site file (`site.toml`).
    pub site: &'a Path,
    /// The output folder (prepared by the caller).
    pub out: &'a Path,
    /// N, when not counted from `members.csv` beside the map.
    pub members: Option<u64>,
    /// B.
    pub replicates: usize,
    pub seed: u64,
}

/// The score of a map, and the files written.
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub members: u64,
    /// Where N came from (`members.csv`'s path, or `--members`).
    pub members_from: String,
    pub counts: LevelCounts,
    pub points: Vec<RocPoint>,
    pub auroc: f64,
    pub band: RocBand,
    /// The evaluation domain in words.
    pub domain: String,
    pub files: Vec<PathBuf>,
}

/// `evaluate.json`.
#[derive(Serialize)]
struct Summary<'a> {
    map: String,
    site: String,
    members: u64,
    members_from: &'a str,
    auroc: f64,
    auroc_q05: f64,
    auroc_q95: f64,
    /// The replicates' mean AUROC minus the estimate: the Monte Carlo noise's bias, about.
    auroc_bootstrap_bias: f64,
    interval: String,
    replicates: usize,
    seed: u64,
    domain: &'a str,
    domain_cells: u64,
    observed_affected_cells: u64,
    observed_unaffected_cells: u64,
    cell_m: f64,
    roc: &'static str,
}

/// How the curve and the interval are defined, for the outputs.
pub const ROC_DEFINITION: &str = "for each distinct level t = k/N of the map in the domain: TPR = observed-affected cells with p >= t / observed-affected cells, FPR = observed-unaffected cells with p >= t / observed-unaffected cells; AUROC by the trapezoid rule over these points with (0,0) and (1,1)";

/// Scores the map of `req` against the site's outline and writes [`ROC_CSV`],
/// [`EVALUATE_JSON`] and [`ROC_PNG`] into `req.out`.
pub fn evaluate(req: &EvaluateRequest) -> Result<Evaluation, HazardError> {
    let map = read_map(req.map)?;
    let (members, members_from) = match req.members {
        Some(0) => {
            return Err(HazardError::Other(
                "--members 0: give the number of successful members the map was counted over"
                    .into(),
            ));
        }
        Some(n) => (n, "--members".to_string()),
        None => members_beside(req.map)?,
    };
    let site = Site::load(req.site).map_err(|e| HazardError::Other(e.to_string()))?;
    check_crs(req, &site.geom, &map.geom)?;
    let observed = observed_on(req.site, &site, &map.geom)?;
    let (domain, domain_words) = domain_on(&site, &map);
    let counts = LevelCounts::from_map(&map.data, &observed, &domain, members).map_err(|e| {
        FileError::invalid(
            req.map,
            format!("{e} (N = {members} from {members_from}; give the right N with --members)"),
        )
    })?;
    check_classes(req, &counts, &domain_words)?;
    let points = roc::roc_curve(&counts);
    let auroc = roc::auroc(&points);
    let band = roc::bootstrap(&counts, &points, req.replicates, req.seed)
        .map_err(|e| HazardError::Other(format!("--replicates: {e}")))?;
    let mut ev = Evaluation {
        members,
        members_from,
        counts,
        points,
        auroc,
        band,
        domain: domain_words,
        files: Vec::new(),
    };
    write_outputs(req, &map.geom, &mut ev)?;
    Ok(ev)
}

/// The map, with at least one valid cell.
fn read_map(path: &Path) -> Result<Raster<f64>, HazardError> {
    let map = io::read_raster(path).map_err(|e| FileError::invalid(path, e.to_string()))?;
    if !map.data.iter().any(|v| v.is_finite()) {
        return Err(FileError::invalid(
            path,
            "the map has no valid cells (all NODATA); give a probability raster of `granava hazard` (prob_<field>_gt_<v>.tif) from an ensemble with successful members",
        )
        .into());
    }
    Ok(map)
}

/// N: the rows of `members.csv` beside `map` whose `status` is `ok`.
fn members_beside(map: &Path) -> Result<(u64, String), HazardError> {
    let dir = map.parent().unwrap_or(Path::new("."));
    let path = dir.join(MEMBERS_CSV);
    if !path.is_file() {
        return Err(FileError::invalid(
            map,
            format!(
                "the number of members is counted in {} beside the map (written by `granava hazard`), and there is none; give it with --members N (the successful members the map was counted over)",
                path.display()
            ),
        )
        .into());
    }
    let bad = |msg: String| -> HazardError { FileError::invalid(&path, msg).into() };
    let mut r = csv::Reader::from_path(&path).map_err(|e| bad(e.to_string()))?;
    let status = r
        .headers()
        .map_err(|e| bad(e.to_string()))?
        .iter()
        .position(|h| h == "status")
        .ok_or_else(|| {
            bad("has no `status` column; is it a `granava hazard` members.csv? Give N with --members".into())
        })?;
    let mut ok = 0u64;
    for rec in r.records() {
        let rec = rec.map_err(|e| bad(e.to_string()))?;
        ok += u64::from(rec.get(status) == Some("ok"));
    }
    if ok == 0 {
        return Err(bad(
            "lists no member with `status` = ok: the map was made from none".into(),
        ));
    }
    Ok((ok, path.display().to_string()))
}

/// The site's DEM and the map in one CRS, where both say which.
fn check_crs(req: &EvaluateRequest, site: &GridGeom, map: &GridGeom) -> Result<(), HazardError> {
    if let (Some(a), Some(b)) = (site.crs_wkt.as_deref(), map.crs_wkt.as_deref())
        && !io::crs_equivalent(a, b)
    {
        let name = |w: &str| w.split('"').nth(1).unwrap_or("?").to_string();
        return Err(FileError::invalid(
            req.site,
            format!(
                "`scene`: the site's DEM is in CRS \"{}\" but the map {} is in \"{}\"; score a map of the site's own scene (or reproject one of them)",
                name(a),
                req.map.display(),
                name(b)
            ),
        )
        .into());
    }
    Ok(())
}

/// The observed affected cells on the map's grid.
fn observed_on(path: &Path, site: &Site, g: &GridGeom) -> Result<Vec<bool>, HazardError> {
    let Some(polys) = &site.affected else {
        return Err(FileError::invalid(
            path,
            format!(
                "`affected`: the site has no observed affected outline to score a map against; add `affected = \"outline.geojson\"` (or `affected_raster`) to its {SITE_FILE}"
            ),
        )
        .into());
    };
    Ok(rasterize(g, polys))
}

/// The evaluation domain on the map's grid, and the words for it.
fn domain_on(site: &Site, map: &Raster<f64>) -> (Vec<bool>, String) {
    let valid = map.data.iter().map(|v| v.is_finite());
    match (&site.domain_polygons, &site.file.domain) {
        (Some(polys), Some(f)) => {
            let inside = rasterize(&map.geom, polys);
            let d = valid.zip(inside).map(|(a, b)| a && b).collect();
            let words = format!(
                "the map's valid (non-NODATA) cells inside the site's `domain` polygons ({})",
                f.display()
            );
            (d, words)
        }
        _ => (
            valid.collect(),
            "the map's valid (non-NODATA) cells, i.e. the scene's DEM".to_string(),
        ),
    }
}

/// Both classes present in the domain, else an error naming what to change.
fn check_classes(req: &EvaluateRequest, c: &LevelCounts, domain: &str) -> Result<(), HazardError> {
    if c.n_positive() + c.n_negative() == 0 {
        return Err(FileError::invalid(
            req.site,
            format!("`domain`: no cell of the map lies in the evaluation domain ({domain}); give a `domain` that overlaps the map, or none"),
        )
        .into());
    }
    if c.n_positive() == 0 {
        return Err(FileError::invalid(
            req.site,
            format!(
                "`affected`: the observed outline covers no cell centre of the map {} in the evaluation domain ({domain}); is it the site of this map's scene, in its CRS?",
                req.map.display()
            ),
        )
        .into());
    }
    c.check_classes().map_err(|e| {
        FileError::invalid(
            req.site,
            format!("`affected`: {e}: the outline covers the whole domain ({domain}); give a larger `domain` (or none)"),
        )
        .into()
    })
}

/// `roc.csv`, `evaluate.json`, `roc.png`.
fn write_outputs(
    req: &EvaluateRequest,
    g: &GridGeom,
    ev: &mut Evaluation,
) -> Result<(), HazardError> {
    let herr = |e: &dyn std::fmt::Display| HazardError::Other(e.to_string());
    let csv = req.out.join(ROC_CSV);
    io::write_csv_atomic(&csv, &csv_rows(ev)).map_err(|e| herr(&e))?;
    let (np, nn) = (ev.counts.n_positive(), ev.counts.n_negative());
    let s = Summary {
        map: req.map.display().to_string(),
        site: req.site.display().to_string(),
        members: ev.members,
        members_from: &ev.members_from,
        auroc: ev.auroc,
        auroc_q05: ev.band.auroc.0,
        auroc_q95: ev.band.auroc.1,
        auroc_bootstrap_bias: ev.band.auroc_mean - ev.auroc,
        interval: interval_words(&ev.band),
        replicates: ev.band.replicates,
        seed: ev.band.seed,
        domain: &ev.domain,
        domain_cells: np + nn,
        observed_affected_cells: np,
        observed_unaffected_cells: nn,
        cell_m: g.cell,
        roc: ROC_DEFINITION,
    };
    let json = serde_json::to_string_pretty(&s).map_err(|e| herr(&e))?;
    let path = req.out.join(EVALUATE_JSON);
    io::write_bytes_atomic(&path, json.as_bytes()).map_err(|e| herr(&e))?;
    let png = req.out.join(ROC_PNG);
    write_png(req, ev, &png).map_err(|e| herr(&e))?;
    ev.files = vec![csv, path, png];
    Ok(())
}

/// The interval's method in words.
pub fn interval_words(b: &RocBand) -> String {
    format!(
        "{} % interval of the members' Monte Carlo error by a parametric bootstrap: each cell's count redrawn as Binomial(N, p) independently, {} replicates, seed {}; the estimate plus the replicates' 5th-95th percentile deviations from their mean",
        shortest(b.level * 100.0),
        b.replicates,
        b.seed
    )
}

/// The curve's rows: threshold, level, rates and their intervals, cells at or above.
fn csv_rows(ev: &Evaluation) -> Vec<Vec<String>> {
    let mut rows = vec![
        [
            "threshold",
            "level_k",
            "tpr",
            "fpr",
            "tpr_q05",
            "tpr_q95",
            "fpr_q05",
            "fpr_q95",
        ]
        .map(String::from)
        .to_vec(),
    ];
    for (i, p) in ev.points.iter().enumerate() {
        let (t, f) = (ev.band.tpr[i], ev.band.fpr[i]);
        rows.push(vec![
            format!("{}", p.threshold),
            p.level.to_string(),
            format!("{}", p.tpr),
            format!("{}", p.fpr),
            format!("{}", t.0),
            format!("{}", t.1),
            format!("{}", f.0),
            format!("{}", f.1),
        ]);
    }
    rows
}

fn write_png(req: &EvaluateRequest, ev: &Evaluation, png: &Path) -> Result<(), plot::PlotError> {
    let name = req
        .map
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let points: Vec<(f64, f64)> = ev.points.iter().map(|p| (p.fpr, p.tpr)).collect();
    let curve = format!(
        "AUROC {:.4} [{:.4}, {:.4}]",
        ev.auroc, ev.band.auroc.0, ev.band.auroc.1
    );
    let band = format!(
        "{} % band: members' Monte Carlo error (bootstrap, B = {})",
        shortest(ev.band.level * 100.0),
        ev.band.replicates
    );
    let title = format!("{name} vs observed outline: {curve}, N = {}", ev.members);
    plot::roc_png(
        png,
        &plot::RocSpec {
            title: &title,
            points: &points,
            fpr_band: &ev.band.fpr,
            tpr_band: &ev.band.tpr,
            band_label: &band,
            curve_label: &curve,
        },
    )
}
