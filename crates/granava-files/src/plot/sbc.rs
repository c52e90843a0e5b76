//! The figure of a simulation-based calibration (`granava coverage`): per parameter, the
//! histogram of the truth's ranks with the band a uniform histogram stays in; below, the
//! coverage of the central credible intervals against their nominal level with its band.

use std::path::Path;

use plotters::prelude::*;

use super::PlotError;
use crate::plot;
use granava_core::numfmt::tick;

/// One parameter's rank histogram.
pub struct SbcRanks<'a> {
    pub name: &'a str,
    /// Counts per bin, lowest ranks first.
    pub counts: &'a [usize],
    /// The counts one bin stays between under uniform ranks.
    pub band: (f64, f64),
    /// The expected count per bin.
    pub expected: f64,
}

/// Coverage against nominal level.
pub struct SbcCoverage<'a> {
    /// Nominal levels (0..1).
    pub levels: &'a [f64],
    /// Per level, the band of a calibrated posterior's coverage.
    pub band: &'a [(f64, f64)],
    /// Per parameter: its name and its coverage at each level.
    pub names: &'a [&'a str],
    pub coverage: &'a [Vec<f64>],
}

const BAND: RGBColor = RGBColor(215, 215, 215);
const BARS: RGBColor = RGBColor(110, 140, 200);

/// Writes the figure to `path`.
pub fn sbc_png(
    path: &Path,
    title: &str,
    ranks: &[SbcRanks],
    cov: &SbcCoverage,
) -> Result<(), PlotError> {
    let d = ranks.len();
    if d == 0 || cov.levels.is_empty() {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            msg: "no parameters or no levels".into(),
        });
    }
    let w = (380 * d as u32).max(760);
    plot::write_atomic(path, (w, 800), |root| {
        let body = root.titled(title, plot::font(20.0))?;
        let (top, bottom) = body.split_vertically(380);
        for (r, area) in ranks.iter().zip(top.split_evenly((1, d))) {
            histogram(&area, r)?;
        }
        coverage(&bottom, cov)
    })
}

fn histogram(area: &plot::Area, r: &SbcRanks) -> plot::Res {
    let b = r.counts.len().max(1) as f64;
    let ymax = r
        .counts
        .iter()
        .map(|c| *c as f64)
        .fold(r.band.1, f64::max)
        .max(1.0)
        * 1.15;
    let mut ch = ChartBuilder::on(area)
        .margin(10)
        .caption(r.name, plot::font(16.0))
        .x_label_area_size(45)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..1.0, 0.0..ymax)?;
    ch.configure_mesh()
        .disable_mesh()
        .x_labels(5)
        .y_labels(5)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .x_desc("rank / (L + 1)")
        .y_desc("replicates")
        .label_style(plot::font(12.0))
        .axis_desc_style(plot::font(14.0))
        .draw()?;
    ch.draw_series([Rectangle::new(
        [(0.0, r.band.0), (1.0, r.band.1)],
        BAND.filled(),
    )])?;
    ch.draw_series(r.counts.iter().enumerate().map(|(k, c)| {
        let x0 = k as f64 / b;
        Rectangle::new(
            [(x0 + 0.1 / b, 0.0), (x0 + 0.9 / b, *c as f64)],
            BARS.filled(),
        )
    }))?;
    ch.draw_series(LineSeries::new(
        [(0.0, r.expected), (1.0, r.expected)],
        BLACK.stroke_width(1),
    ))?;
    Ok(())
}

fn coverage(area: &plot::Area, cov: &SbcCoverage) -> plot::Res {
    let mut ch = ChartBuilder::on(area)
        .margin(14)
        .caption(
            "coverage of the central credible intervals",
            plot::font(16.0),
        )
        .x_label_area_size(45)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)?;
    ch.configure_mesh()
        .disable_mesh()
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .x_desc("nominal level")
        .y_desc("fraction of replicates covered")
        .label_style(plot::font(12.0))
        .axis_desc_style(plot::font(14.0))
        .draw()?;
    let poly: Vec<(f64, f64)> = cov
        .levels
        .iter()
        .zip(cov.band)
        .map(|(a, b)| (*a, b.0))
        .chain(
            cov.levels
                .iter()
                .zip(cov.band)
                .rev()
                .map(|(a, b)| (*a, b.1)),
        )
        .collect();
    ch.draw_series([Polygon::new(poly, BAND.filled())])?
        .label("family-wise band of a calibrated posterior")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], BAND.filled()));
    ch.draw_series(LineSeries::new(
        [(0.0, 0.0), (1.0, 1.0)],
        BLACK.stroke_width(1),
    ))?;
    for (k, (name, c)) in cov.names.iter().zip(cov.coverage).enumerate() {
        let col = Palette99::pick(k).to_rgba();
        let pts: Vec<(f64, f64)> = cov.levels.iter().copied().zip(c.iter().copied()).collect();
        ch.draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], col.stroke_width(2)));
        ch.draw_series(pts.iter().map(|p| Circle::new(*p, 4, col.filled())))?;
    }
    ch.configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(plot::font(13.0))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(120, 120, 120))
        .draw()?;
    Ok(())
}
