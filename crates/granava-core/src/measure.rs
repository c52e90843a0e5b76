//! Measures of an outcome: affected area, runout along the thalweg, the high percentile and
//! the cell of a peak field's maximum. Pure functions on grids.

use serde::Serialize;
use statrs::statistics::{Data, OrderStatistics};

use crate::scene::Scene;
use crate::solver::Outcome;
use crate::terrain::{Raster, gradient};

/// Slope (degrees) beyond which the depth-averaged equations are outside their validity: the
/// flow detaches from such a bed (docs/MODEL.md, "Cliffs"). The console names a maximum there.
pub const CLIFF_SLOPE_DEG: f64 = 60.0;

/// The quantile that `summary.json` reports beside each maximum (its 99.9th percentile).
pub const HIGH_QUANTILE: f64 = 0.999;

/// Cells whose peak pressure exceeds `threshold_kpa`.
pub fn affected_mask(out: &Outcome, threshold_kpa: f64) -> Vec<bool> {
    out.peak_pressure_kpa
        .iter()
        .map(|p| *p > threshold_kpa)
        .collect()
}

/// Affected area (m², horizontal projection).
pub fn affected_area_m2(scene: &Scene, mask: &[bool]) -> f64 {
    mask.iter().filter(|m| **m).count() as f64 * scene.dem.geom.cell_area()
}

/// Runout (m along the thalweg, horizontal): the furthest thalweg position, within the corridor,
/// of a cell in `mask`. `None` without a thalweg or when no masked cell lies in the corridor.
pub fn runout_m(scene: &Scene, mask: &[bool]) -> Option<f64> {
    let s = scene.thalweg_s.as_ref()?;
    s.iter()
        .zip(mask)
        .filter(|(sv, m)| **m && sv.is_finite())
        .map(|(sv, _)| *sv)
        .reduce(f64::max)
}

/// Runout point and the runout (alpha) angle: the angle of the line from the highest released
/// cell to the lowest masked cell at the runout position, measured along the thalweg.
pub fn runout_angle_deg(scene: &Scene, mask: &[bool], runout: f64) -> Option<f64> {
    let s = scene.thalweg_s.as_ref()?;
    let z = &scene.dem.data;
    let mut top: Option<(f64, f64)> = None;
    let mut source = |c: usize| {
        if s[c].is_finite() && top.is_none_or(|(zt, _)| z[c] > zt) {
            top = Some((z[c], s[c]));
        }
    };
    for (c, h) in scene.release_depth.iter().enumerate() {
        if *h > 0.0 {
            source(c);
        }
    }
    if let Some(inf) = &scene.inflow {
        for &(c, _) in &inf.cells {
            source(c);
        }
    }
    let (zt, st) = top?;
    let cell = scene.dem.geom.cell;
    let zr = s
        .iter()
        .zip(mask)
        .enumerate()
        .filter(|(_, (sv, m))| **m && (**sv - runout).abs() <= cell)
        .map(|(c, _)| z[c])
        .reduce(f64::min)?;
    let ds = runout - st;
    (ds > 0.0).then(|| ((zt - zr) / ds).atan().to_degrees())
}

/// Cells the flow reached: peak slope-normal depth above `front_depth_m`, the threshold of the
/// arrival time and the front (`output.front_depth_m`).
pub fn reached_mask(out: &Outcome, front_depth_m: f64) -> Vec<bool> {
    out.peak_depth.iter().map(|d| *d > front_depth_m).collect()
}

/// The `q` quantile (0 ≤ q ≤ 1) of the finite `values`, NaN when there are none. The rule is
/// statrs' `OrderStatistics::quantile`, Hyndman & Fan's type 8 (numpy's
/// `method="median_unbiased"`): with the n values sorted x₁ ≤ … ≤ xₙ and h = (n + 1/3) q + 1/3,
/// x₍⌊h⌋₎ + (h − ⌊h⌋)(x₍⌊h⌋+1₎ − x₍⌊h⌋₎), the minimum for h < 1 and the maximum for h ≥ n.
pub fn quantile(values: impl IntoIterator<Item = f64>, q: f64) -> f64 {
    let v: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    Data::new(v).quantile(q)
}

/// Bed slope (degrees) of DEM cell (i, j): atan |∇z| with the central differences of
/// [`gradient`], the tan θ of the solver's metric.
pub fn slope_deg(dem: &Raster<f64>, i: usize, j: usize) -> f64 {
    let (zx, zy) = gradient(dem, i, j);
    zx.hypot(zy).atan().to_degrees()
}

/// A cell of a run's rasters: its column and row as the rasters are written (row 0 at the
/// north, the I/O layer's order), the map coordinates of its centre and the bed slope there.
#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct CellAt {
    pub col: usize,
    pub row: usize,
    pub x: f64,
    pub y: f64,
    pub slope_deg: f64,
}

/// A peak field's maximum, where it is, and its high quantile over the reached cells.
#[derive(Clone, Debug, PartialEq)]
pub struct Extremes {
    /// The largest finite value of the field over every cell (0 when none is positive).
    pub max: f64,
    /// Where `max` is (the first such cell in storage order); `None` when no value is positive.
    pub cell: Option<CellAt>,
    /// The [`HIGH_QUANTILE`] quantile ([`quantile`]) over the `reached` cells; `None` when
    /// none is.
    pub high: Option<f64>,
}

/// The maximum of `field` (one value per cell of `dem`'s grid), its cell with the bed slope of
/// `dem` there, and the [`HIGH_QUANTILE`] quantile of `field` over the cells in `reached`.
pub fn extremes(dem: &Raster<f64>, field: &[f64], reached: &[bool]) -> Extremes {
    let g = &dem.geom;
    let mut best: Option<(usize, f64)> = None;
    for (c, v) in field.iter().enumerate() {
        if v.is_finite() && *v > 0.0 && best.is_none_or(|(_, b)| *v > b) {
            best = Some((c, *v));
        }
    }
    let cell = best.map(|(c, _)| {
        let (i, j) = (c % g.ncols, c / g.ncols);
        let (x, y) = g.center(i, j);
        CellAt {
            col: i,
            row: g.nrows - 1 - j,
            x,
            y,
            slope_deg: slope_deg(dem, i, j),
        }
    });
    let q = quantile(
        field
            .iter()
            .zip(reached)
            .filter(|(_, r)| **r)
            .map(|(v, _)| *v),
        HIGH_QUANTILE,
    );
    Extremes {
        max: best.map_or(0.0, |(_, v)| v),
        cell,
        high: q.is_finite().then_some(q),
    }
}

/// A quantity of the solver's series at `t_s`: linear between the recorded rows where it is
/// finite, the last such row's value once the run has stopped before `t_s`, the first one's
/// before it starts; NaN where no row has one.
pub fn series_at(
    series: &[crate::solver::SeriesRow],
    t_s: f64,
    value: impl Fn(&crate::solver::SeriesRow) -> f64,
) -> f64 {
    let mut before: Option<(f64, f64)> = None;
    for r in series {
        let v = value(r);
        if !v.is_finite() {
            continue;
        }
        if r.t_s >= t_s {
            return match before {
                Some((t0, v0)) if r.t_s > t0 => v0 + (t_s - t0) / (r.t_s - t0) * (v - v0),
                _ => v,
            };
        }
        before = Some((r.t_s, v));
    }
    before.map_or(f64::NAN, |b| b.1)
}

/// Front position along the thalweg (m) at `t_s` ([`series_at`]); NaN without any.
pub fn front_at(series: &[crate::solver::SeriesRow], t_s: f64) -> f64 {
    series_at(series, t_s, |r| r.front_m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::GridGeom;

    #[test]
    fn quantile_is_hyndman_fan_type_8() {
        // 1, 2, …, 2000 shuffled: h = (2000 + 1/3)·0.999 + 1/3 = 1998.666 33…, and with
        // x_k = k the interpolation x₁₉₉₈ + (h − 1998)(x₁₉₉₉ − x₁₉₉₈) is h.
        let v: Vec<f64> = (0..2000).map(|k| ((k * 7919) % 2000 + 1) as f64).collect();
        assert!(
            (quantile(v.iter().copied(), 0.999) - ((2000.0 + 1.0 / 3.0) * 0.999 + 1.0 / 3.0)).abs()
                < 1e-9
        );
        // Median of 1..=10: h = 5.5, halfway between 5 and 6; NaN ignored.
        let w = (1..=10).map(f64::from).chain([f64::NAN]);
        assert!((quantile(w, 0.5) - 5.5).abs() < 1e-12);
        // Few values: h ≥ n gives the maximum.
        assert_eq!(quantile([3.0, 1.0, 2.0], 0.999), 3.0);
        assert!(quantile([f64::NAN], 0.5).is_nan());
    }

    #[test]
    fn extremes_name_the_cell_as_written_and_its_slope() {
        // 4 × 3 grid, 10 m cells, bed rising 10 m per cell in x: 45° everywhere.
        let g = GridGeom::new(4, 3, 100.0, 200.0, 10.0);
        let dem = Raster {
            data: (0..12).map(|c| 10.0 * (c % 4) as f64).collect(),
            geom: g,
        };
        let mut f = vec![0.0; 12];
        f[4 + 2] = 9.0; // cell (2, 1): row 1 from the south is row 1 from the north of 3
        f[8 + 1] = 5.0; // cell (1, 2): the north row, row 0 as written
        let reached = f.iter().map(|v| *v > 0.0).collect::<Vec<_>>();
        let e = extremes(&dem, &f, &reached);
        assert_eq!(e.max, 9.0);
        let c = e.cell.expect("a maximum");
        assert_eq!((c.col, c.row, c.x, c.y), (2, 1, 125.0, 215.0));
        assert!((c.slope_deg - 45.0).abs() < 1e-9);
        assert_eq!(e.high, Some(9.0));
        let none = extremes(&dem, &[0.0; 12], &[false; 12]);
        assert_eq!((none.max, none.cell, none.high), (0.0, None, None));
    }
}
