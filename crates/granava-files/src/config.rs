//! Scene files (TOML), one concern per file: the file's types and how it is read
//! (`scene_file`), dotted keys and overrides (`key`), resolution into a `Scene` (`resolve`),
//! what it releases (`release`), forest and dams (`obstacles`), variants of a scene read once
//! (`base`), and the calibration file (`calibration`).
//!
//! Relative paths in a scene are resolved against the scene file's directory, and the resolved
//! scene (written next to every result) holds them absolute, so it can be re-run from anywhere.

use std::path::{Path, PathBuf};

use crate::io::{self, FileError, IoError};
use granava_core::terrain::Raster;

mod base;
pub mod calibration;
mod inflow;
mod key;
mod obstacles;
mod release;
mod resolve;
mod scene_file;
pub use base::SceneBase;
pub use key::{DottedKey, OverrideError, parse_override, set_dotted};
pub use obstacles::{DamCfg, MAX_DAM_HEIGHT_M, ResistanceCfg};
pub use release::{MAX_THICKNESS_M, Scenario, folder_name};
pub use resolve::{load_scene, thalweg_coordinates};
pub use scene_file::{
    Band, ErodibleCfg, InflowCfg, InputDigest, MaterialCfg, OutputCfg, PathList, ReleaseCfg,
    SceneFile, SecondaryCfg, TerrainCfg, changed_input, digest_lines, read_scene_file,
};

/// A configuration error; the message names the file and the key, and says how to fix it.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The scene file, or a file it names, is unreadable or wrong.
    #[error(transparent)]
    File(#[from] FileError),
}

impl From<IoError> for ConfigError {
    fn from(e: IoError) -> Self {
        ConfigError::File(e.into())
    }
}

/// `p` made absolute against `base` (the folder of the file that names it), with `.` and `..`
/// removed lexically so that messages show `/site/results/x`, not `/site/configs/../results/x`.
pub fn abs(base: &Path, p: &Path) -> PathBuf {
    use std::path::Component;
    let j = if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    };
    let j = std::path::absolute(&j).unwrap_or(j);
    let mut out = PathBuf::new();
    for c in j.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            c => out.push(c),
        }
    }
    out
}

/// Refuses a non-finite coordinate (TOML's `nan` and `inf` are numbers) in the inline points
/// of `key`: a NaN vertex would make every cell's inside test fail or pass.
fn finite_points(path: &Path, key: &str, pts: &[[f64; 2]]) -> Result<(), ConfigError> {
    match pts
        .iter()
        .position(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        Some(k) => Err(FileError::invalid(
            path,
            format!(
                "{key}: point {k} (counting from 0) is [{}, {}]; every coordinate must be a finite map coordinate (m)",
                pts[k][0], pts[k][1]
            ),
        )
        .into()),
        None => Ok(()),
    }
}

fn check_crs(
    scene: &Path,
    dem: &Raster<f64>,
    file: &Path,
    crs: Option<&str>,
) -> Result<(), ConfigError> {
    if let (Some(a), Some(b)) = (dem.geom.crs_wkt.as_deref(), crs)
        && !io::crs_equivalent(a, b)
    {
        let name = |w: &str| w.split('"').nth(1).unwrap_or("?").to_string();
        return Err(FileError::invalid(
            scene,
            format!(
                "{} is in CRS \"{}\" but the DEM is in \"{}\"; reproject one of them (e.g. in QGIS) so both use the same CRS",
                file.display(),
                name(b),
                name(a)
            ),
        ).into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use granava_core::terrain::{GridGeom, Polyline};

    /// Row by row, the thalweg coordinates are the per-cell projections bit for bit: a zigzag
    /// line crossing the grid diagonally and leaving it, with NODATA cells, for corridors from
    /// under a cell to wider than the grid.
    #[test]
    fn thalweg_coordinates_are_the_per_cell_projections() {
        let g = GridGeom::new(60, 45, 100.0, 200.0, 2.0);
        let mut dem = Raster::filled(g.clone(), 1.0);
        for c in (0..g.len()).step_by(7) {
            dem.data[c] = f64::NAN;
        }
        let line = Polyline {
            points: vec![
                (90.0, 190.0),
                (130.0, 230.0),
                (125.0, 231.0),
                (190.0, 260.0),
                (250.0, 250.0),
            ],
        };
        for half_width in [0.7, 7.0, 25.0, 500.0] {
            let rows = thalweg_coordinates(&dem, &line, half_width);
            let mut inside = 0;
            for j in 0..g.nrows {
                for i in 0..g.ncols {
                    let (x, y) = g.center(i, j);
                    let one = line
                        .project_within(x, y, half_width)
                        .filter(|(_, d)| *d <= half_width && dem.get(i, j).is_finite())
                        .map_or(f64::NAN, |(s, _)| s);
                    let c = g.idx(i, j);
                    assert_eq!(rows[c].to_bits(), one.to_bits(), "cell ({i}, {j})");
                    inside += usize::from(one.is_finite());
                }
            }
            assert!(
                inside > 0 && inside < g.len(),
                "{half_width}: {inside} cells"
            );
        }
    }
}
