//! Site observations (`observations/<site>/site.toml`) and synthetic twins made from a run.
//!
//! A site file names the scene it belongs to and what was observed there: the affected area
//! (polygons), the deposit outline, the deposit volume (a value with σ, or a range), runout
//! points, front positions along the thalweg at given times and flow volumes at given times.
//! Every observation is optional, but a site must hold at least one. Relative paths are
//! resolved against the site file's directory. [`Site::load`] reads the scene's DEM (through
//! [`config::load_scene`](granava_files::config::load_scene)) and checks every polygon against it: not
//! empty, inside the DEM extent, no ring crossing itself, and the same CRS as the DEM where both
//! are known.
//!
//! ```toml
//! name = "avaKot (synthetic twin)"
//! scene = "../../configs/avakot.toml"       # relative to this file
//! affected = "affected.geojson"            # optional: .geojson or .shp, one or more polygons
//! deposit = "deposit.geojson"              # optional
//! domain = "domain.geojson"                # optional evaluation domain (default: the cells
//!                                          # in the scene's thalweg corridor, else the DEM)
//! runout_points = [[x, y]]                 # optional, map coordinates (m)
//! notes = "free text"                      # optional
//! deposit_volume = { value_m3 = 1.2e5, sigma_m3 = 1e4 }   # or { min_m3 = 1e5, max_m3 = 3e5 }
//! front_positions = [{ t_s = 60.0, distance_m = 1200.0 }] # along the thalweg (m)
//! flow_volumes = [{ t_s = 200.0, volume_m3 = 2.2e5 }]    # volume of the avalanche at t
//! [[point]]                                # optional, repeatable: a point observation
//! name = "radar"                           # names the terms speed_radar, arrival_radar
//! x = 1500.0                               # map coordinates (m), on the DEM
//! y = 300.0
//! peak_speed_m_s = { value = 32.0, sigma = 3.0 }  # the cell's peak speed; sd (m/s)
//! arrival_time_s = { value = 41.0, sigma = 2.0 }  # when the flow reached it; sd (s)
//! [affected_by]                            # what "affected" means (default as AvaFrame):
//! field = "peak_pressure_kpa"              # or "peak_depth_m", "peak_speed_m_s"
//! threshold = 1.0                          # affected where the peak field exceeds it
//! ```
//!
//! [`make_twin`] runs a scene and writes such a site from the result (`granava observe`), with
//! optional seeded outline jitter, volume error and runout error, and a `truth.toml` of the
//! parameters used and of the noise given ([`TwinNoise`], in the units a calibration states
//! its σ in, so that a calibration can say when its σ is not the twin's).
//!
//! `file` holds the site file's types, their loading and validation; `twin` makes twins and
//! uses `file` (to write a site file and load it back), never the other way round.

mod file;
mod twin;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use granava_core::solver::SolverError;
use granava_files::config::ConfigError;
use granava_files::io::{FileError, IoError};

pub use file::{
    AffectedBy, AffectedField, FlowVolume, FrontPosition, PointObs, Site, SiteFile, ValueSd,
    Volume, VolumeCfg, read_site_file, ring_crossing,
};
pub use twin::{RasterSiteRequest, TwinReport, TwinRequest, make_twin, site_from_raster};

/// File name of a site inside its folder.
pub const SITE_FILE: &str = "site.toml";
/// File name of a twin's truth inside its folder.
pub const TRUTH_FILE: &str = "truth.toml";
/// Final depth (m) above which a twin's cell counts as deposit.
pub const DEPOSIT_DEPTH_M: f64 = 0.1;

/// The noise a twin's observations were given (`truth.toml`'s `[noise]`), in the units of a
/// calibration's `[likelihood]`; 0: exact.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwinNoise {
    /// Largest move of an outline vertex (m), uniform over the disc.
    pub outline_jitter_m: f64,
    /// The vertices' positional sd per axis (m): the jitter / 2 (E x² = r²/4 over a disc),
    /// what `likelihood.outline_sd_m` states.
    pub outline_sd_m: f64,
    /// sd of ln(deposit volume), what `likelihood.volume_sigma` states.
    pub volume_sigma: f64,
    /// sd of the runout along the thalweg (m), what `likelihood.runout_sigma_m` states.
    pub runout_sigma_m: f64,
    /// sd of each front position (m), what `likelihood.front_sigma_m` states.
    #[serde(default)]
    pub front_sigma_m: f64,
}

impl TwinNoise {
    /// The noise a request gives.
    pub fn of(req: &TwinRequest) -> TwinNoise {
        TwinNoise {
            outline_jitter_m: req.outline_jitter_m,
            outline_sd_m: req.outline_jitter_m / 2.0,
            volume_sigma: req.volume_error.unwrap_or(0.0),
            runout_sigma_m: req.runout_error_m.unwrap_or(0.0),
            front_sigma_m: req.front_error_m.unwrap_or(0.0),
        }
    }

    /// The noise recorded in the `truth.toml` beside a site file, if it is a twin's. A truth
    /// written before `[noise]` existed has `outline_jitter_m` and `volume_error` at the top
    /// and an exact runout point (those twins had no runout noise).
    pub fn beside(site_file: &Path) -> Option<TwinNoise> {
        let text = std::fs::read_to_string(site_file.parent()?.join(TRUTH_FILE)).ok()?;
        let t: toml::Table = toml::from_str(&text).ok()?;
        if let Some(n) = t.get("noise") {
            return n.clone().try_into().ok();
        }
        let num = |k: &str| {
            t.get(k)
                .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
                .unwrap_or(0.0)
        };
        let jitter = num("outline_jitter_m");
        Some(TwinNoise {
            outline_jitter_m: jitter,
            outline_sd_m: jitter / 2.0,
            volume_sigma: num("volume_error"),
            runout_sigma_m: 0.0,
            front_sigma_m: 0.0,
        })
    }
}

/// Error of a site file or of making a twin. Each message names the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum SiteError {
    /// The site file, or a file it names, is unreadable or wrong.
    #[error(transparent)]
    File(#[from] FileError),
    /// A polygon layer the site file names under `key` cannot be read.
    #[error("{path}: `{key}`: {source}")]
    Layer {
        path: PathBuf,
        key: &'static str,
        source: IoError,
    },
    /// The scene the site file names cannot be loaded.
    #[error("{path}: `scene`: {source}")]
    Scene {
        path: PathBuf,
        source: Box<ConfigError>,
    },
    /// The scene of a twin (with its overrides) cannot be loaded.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The run of a twin's scene failed.
    #[error("simulating {path}: {source}")]
    Solver { path: PathBuf, source: SolverError },
    /// A request to `granava observe` that cannot be met, or a twin that cannot be written.
    #[error("{0}")]
    Request(String),
}

impl From<IoError> for SiteError {
    fn from(e: IoError) -> Self {
        SiteError::File(e.into())
    }
}
