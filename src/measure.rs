//! Measures of an outcome: affected area, runout along the thalweg. Pure functions on grids.

use crate::scene::Scene;
use crate::solver::Outcome;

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
