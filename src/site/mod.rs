//! Site observations (`observations/<site>/site.toml`) and synthetic twins made from a run.
//!
//! A site file names the scene it belongs to and what was observed there: the affected area
//! (polygons), the deposit outline, the deposit volume (a value with σ, or a range), runout
//! points, front positions along the thalweg at given times and flow volumes at given times.
//! Every observation is optional, but a site must hold at least one. Relative paths are
//! resolved against the site file's directory. [`Site::load`] reads the scene's DEM (through
//! [`config::load_scene`](crate::config::load_scene)) and checks every polygon against it: not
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
//! [affected_by]                            # what "affected" means (default as AvaFrame):
//! field = "peak_pressure_kpa"              # or "peak_depth_m", "peak_speed_m_s"
//! threshold = 1.0                          # affected where the peak field exceeds it
//! ```
//!
//! [`make_twin`] runs a scene and writes such a site from the result (`granava observe`), with
//! optional seeded outline jitter and volume error, and a `truth.toml` of the parameters used.
//!
//! `file` holds the site file's types, their loading and validation; `twin` makes twins and
//! uses `file` (to write a site file and load it back), never the other way round.

mod file;
mod twin;

use std::path::PathBuf;

use crate::config::ConfigError;
use crate::io::{FileError, IoError};
use crate::solver::SolverError;

pub use file::{
    AffectedBy, AffectedField, FlowVolume, FrontPosition, Site, SiteFile, Volume, VolumeCfg,
    ring_crossing,
};
pub use twin::{RasterSiteRequest, TwinReport, TwinRequest, make_twin, site_from_raster};

/// File name of a site inside its folder.
pub const SITE_FILE: &str = "site.toml";
/// File name of a twin's truth inside its folder.
pub const TRUTH_FILE: &str = "truth.toml";
/// Final depth (m) above which a twin's cell counts as deposit.
pub const DEPOSIT_DEPTH_M: f64 = 0.1;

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
