//! The posterior corner plot: marginal histograms with the prior density, the 90 % credible
//! interval and the truth (when known) on the diagonal; posterior draws of each pair below it.

use std::path::Path;

use plotters::prelude::*;

use super::PlotError;
use crate::plot;
use granava_core::numfmt::tick;

/// One parameter of the plot.
pub struct CornerParam<'a> {
    pub name: &'a str,
    pub lo: f64,
    pub hi: f64,
    /// Prior density (not log) on [lo, hi].
    pub prior_pdf: &'a dyn Fn(f64) -> f64,
    /// The 5 % and 95 % posterior quantiles.
    pub q05: f64,
    pub q95: f64,
    pub truth: Option<f64>,
}

const BINS: usize = 30;
/// Colours of the credible interval and of the truth.
const INTERVAL: RGBColor = RGBColor(30, 90, 200);
const TRUTH: RGBColor = RGBColor(210, 30, 30);

/// Where a panel sits: its row and column, and whether it carries the axis labels.
#[derive(Clone, Copy)]
struct Panel {
    i: usize,
    j: usize,
    bottom: bool,
    left: bool,
}

/// Writes the corner plot of `draws` (rows of parameter values) to `path`.
pub fn corner_png(
    path: &Path,
    title: &str,
    params: &[CornerParam],
    draws: &[Vec<f64>],
) -> Result<(), PlotError> {
    let d = params.len();
    if d == 0 || draws.is_empty() {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            msg: "no parameters or no draws".into(),
        });
    }
    let cell = if d <= 2 { 380 } else { 300 };
    let size = (cell * d as u32 + 40, cell * d as u32 + 70);
    plot::write_atomic(path, size, |root| {
        let body = root.titled(title, plot::font(20.0))?;
        let areas = body.split_evenly((d, d));
        for i in 0..d {
            for j in 0..=i {
                let at = Panel {
                    i,
                    j,
                    bottom: i == d - 1,
                    left: j == 0,
                };
                let area = &areas[i * d + j];
                if i == j {
                    marginal(area, &params[i], draws, at)?;
                } else {
                    pair(area, &params[i], &params[j], draws, at)?;
                }
            }
        }
        // Legend in the top-right (empty) corner.
        if d >= 2 {
            legend(&areas[d - 1])?;
        }
        Ok(())
    })
}

/// A diagonal panel: the histogram of parameter i's draws, its prior density, the 90 %
/// interval and the truth.
fn marginal(area: &plot::Area, pi: &CornerParam, draws: &[Vec<f64>], at: Panel) -> plot::Res {
    let i = at.i;
    let w = (pi.hi - pi.lo) / BINS as f64;
    let mut counts = [0usize; BINS];
    for x in draws {
        let b = ((x[i] - pi.lo) / w).floor();
        if b >= 0.0 && (b as usize) < BINS {
            counts[b as usize] += 1;
        }
    }
    let dens: Vec<f64> = counts
        .iter()
        .map(|c| *c as f64 / (draws.len() as f64 * w))
        .collect();
    let grid: Vec<(f64, f64)> = (0..=200)
        .map(|k| {
            let x = pi.lo + (pi.hi - pi.lo) * k as f64 / 200.0;
            (x, (pi.prior_pdf)(x))
        })
        .collect();
    let ymax = dens
        .iter()
        .copied()
        .chain(grid.iter().map(|g| g.1))
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        .max(1e-300)
        * 1.1;
    let mut ch = ChartBuilder::on(area)
        .margin(6)
        .x_label_area_size(if at.bottom { 45 } else { 22 })
        .y_label_area_size(if at.left { 60 } else { 22 })
        .build_cartesian_2d(pi.lo..pi.hi, 0.0..ymax)?;
    let mut mesh = ch.configure_mesh();
    mesh.disable_mesh()
        .y_labels(0)
        .x_labels(4)
        .x_label_formatter(&|v| tick(*v))
        .label_style(plot::font(12.0));
    if at.bottom {
        mesh.x_desc(pi.name).axis_desc_style(plot::font(14.0));
    }
    mesh.draw()?;
    ch.draw_series(dens.iter().enumerate().map(|(k, v)| {
        let x0 = pi.lo + k as f64 * w;
        Rectangle::new([(x0, 0.0), (x0 + w, *v)], RGBColor(160, 175, 200).filled())
    }))?;
    ch.draw_series(LineSeries::new(
        grid.iter().copied().filter(|g| g.1.is_finite()),
        BLACK.stroke_width(2),
    ))?;
    for q in [pi.q05, pi.q95] {
        ch.draw_series(LineSeries::new(
            [(q, 0.0), (q, ymax)],
            INTERVAL.stroke_width(2),
        ))?;
    }
    if let Some(t) = pi.truth {
        ch.draw_series(LineSeries::new(
            [(t, 0.0), (t, ymax)],
            TRUTH.stroke_width(2),
        ))?;
    }
    Ok(())
}

/// A panel below the diagonal: draws of parameter j (x) against parameter i (y), and the
/// truth.
fn pair(
    area: &plot::Area,
    pi: &CornerParam,
    pj: &CornerParam,
    draws: &[Vec<f64>],
    at: Panel,
) -> plot::Res {
    let (i, j) = (at.i, at.j);
    // At most about 3000 points: more only darken the cloud.
    let every = draws.len().div_ceil(3000).max(1);
    let mut ch = ChartBuilder::on(area)
        .margin(6)
        .x_label_area_size(if at.bottom { 45 } else { 22 })
        .y_label_area_size(if at.left { 60 } else { 22 })
        .build_cartesian_2d(pj.lo..pj.hi, pi.lo..pi.hi)?;
    let mut mesh = ch.configure_mesh();
    mesh.disable_mesh()
        .x_labels(4)
        .y_labels(4)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .label_style(plot::font(12.0))
        .axis_desc_style(plot::font(14.0));
    if at.bottom {
        mesh.x_desc(pj.name);
    }
    if at.left {
        mesh.y_desc(pi.name);
    }
    mesh.draw()?;
    ch.draw_series(
        draws
            .iter()
            .step_by(every)
            .map(|x| Circle::new((x[j], x[i]), 1, RGBColor(40, 60, 120).mix(0.35).filled())),
    )?;
    if let (Some(tx), Some(ty)) = (pj.truth, pi.truth) {
        ch.draw_series([Cross::new((tx, ty), 7, TRUTH.stroke_width(3))])?;
    }
    Ok(())
}

fn legend(a: &plot::Area) -> plot::Res {
    let lines = [
        ("posterior (histogram, draws)", RGBColor(160, 175, 200)),
        ("prior density", BLACK),
        ("90 % credible interval", INTERVAL),
        ("truth", TRUTH),
    ];
    for (k, (t, c)) in lines.iter().enumerate() {
        let y = 20 + 24 * k as i32;
        a.draw(&Rectangle::new([(10, y), (34, y + 12)], c.filled()))?;
        a.draw(&Text::new(*t, (42, y - 2), plot::font(15.0)))?;
    }
    Ok(())
}
