//! A release by inflow: a hydrograph poured in at a line or a point of the DEM
//! (`release.inflow`), the cells it enters and the flux it brings.

use super::scene_file::{InflowCfg, SceneFile};
use super::{ConfigError, finite_points};
use crate::io::FileError;
use granava_core::scene::Inflow;
use granava_core::terrain::Raster;
use std::path::Path;

impl SceneFile {
    pub(super) fn inflow(
        &self,
        path: &Path,
        dem: &Raster<f64>,
        c: &InflowCfg,
    ) -> Result<Inflow, ConfigError> {
        let g = &dem.geom;
        for (k, v) in [
            ("depth_m", c.depth_m),
            ("unit_discharge_m2_s", c.unit_discharge_m2_s),
            ("duration_s", c.duration_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(FileError::invalid(
                    path,
                    format!("release.inflow.{k} must be positive, got {v}"),
                )
                .into());
            }
        }
        finite_points(path, "release.inflow.from", &[c.from])?;
        finite_points(path, "release.inflow.to", &[c.to])?;
        let (ax, ay) = (c.from[0], c.from[1]);
        let (bx, by) = (c.to[0], c.to[1]);
        let width = ((bx - ax).powi(2) + (by - ay).powi(2)).sqrt();
        if width <= 0.0 {
            return Err(FileError::invalid(
                path,
                "release.inflow: `from` and `to` are the same point",
            )
            .into());
        }
        // Length of the segment in each cell, by fine sampling (exact sums: each sample carries
        // width/ns, so the lengths add up to the width).
        let ns = ((width / g.cell) * 40.0).ceil().max(40.0) as usize;
        let mut acc: std::collections::BTreeMap<usize, f64> = Default::default();
        for k in 0..ns {
            let s = (k as f64 + 0.5) / ns as f64;
            let (x, y) = (ax + s * (bx - ax), ay + s * (by - ay));
            let Some((i, j)) = g.cell_of(x, y) else {
                return Err(FileError::invalid(
                    path,
                    format!("release.inflow: the segment leaves the DEM at ({x:.1}, {y:.1})"),
                )
                .into());
            };
            let cidx = g.idx(i, j);
            if !dem.data[cidx].is_finite() {
                return Err(FileError::invalid(
                    path,
                    format!(
                        "release.inflow: the segment crosses a NODATA cell at ({x:.1}, {y:.1})"
                    ),
                )
                .into());
            }
            *acc.entry(cidx).or_default() += width / ns as f64;
        }
        let direction = match c.azimuth_deg {
            Some(az) => {
                let a = az.to_radians();
                (a.sin(), a.cos())
            }
            None => {
                let (nx, ny) = (-(by - ay) / width, (bx - ax) / width);
                let (mx, my) = ((ax + bx) / 2.0, (ay + by) / 2.0);
                let z_at = |x: f64, y: f64| {
                    g.cell_of(x, y)
                        .map(|(i, j)| dem.get(i, j))
                        .filter(|z| z.is_finite())
                };
                let plus = z_at(mx + nx * g.cell, my + ny * g.cell);
                let minus = z_at(mx - nx * g.cell, my - ny * g.cell);
                match (plus, minus) {
                    (Some(p), Some(m)) if m < p => (-nx, -ny),
                    (None, Some(_)) => (-nx, -ny),
                    _ => (nx, ny),
                }
            }
        };
        Ok(Inflow {
            cells: acc.into_iter().collect(),
            width_m: width,
            depth_m: c.depth_m,
            unit_discharge_m2_s: c.unit_discharge_m2_s,
            duration_s: c.duration_s,
            direction,
            segment: [(ax, ay), (bx, by)],
        })
    }
}
