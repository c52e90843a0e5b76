//! The ROC figure of `granava evaluate`: the curve of a probability map against an observed
//! outline, its pointwise bootstrap band, and the diagonal of a map that knows nothing.

use std::path::Path;

use plotters::prelude::*;

use super::PlotError;
use crate::plot;
use granava_core::numfmt::tick;

/// What the figure shows.
pub struct RocSpec<'a> {
    pub title: &'a str,
    /// The curve's points (FPR, TPR), rising, without the ends (0, 0) and (1, 1).
    pub points: &'a [(f64, f64)],
    /// Per point: the FPR interval and the TPR interval; empty without a band.
    pub fpr_band: &'a [(f64, f64)],
    pub tpr_band: &'a [(f64, f64)],
    /// The band's label in the legend (its level and method).
    pub band_label: &'a str,
    /// The curve's label in the legend (its AUROC with its interval).
    pub curve_label: &'a str,
}

const BAND: RGBColor = RGBColor(190, 210, 240);
const CURVE: RGBColor = RGBColor(30, 70, 170);

/// Writes the figure to `path`.
pub fn roc_png(path: &Path, spec: &RocSpec) -> Result<(), PlotError> {
    if spec.points.is_empty() {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            msg: "the curve has no points".into(),
        });
    }
    plot::write_atomic(path, (760, 760), |root| {
        let body = root.titled(spec.title, plot::font(16.0))?;
        let mut ch = ChartBuilder::on(&body)
            .margin(16)
            .x_label_area_size(50)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)?;
        ch.configure_mesh()
            .light_line_style(RGBColor(235, 235, 235))
            .x_labels(6)
            .y_labels(6)
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .x_desc("false-positive rate (observed-unaffected cells with p ≥ threshold)")
            .y_desc("true-positive rate (observed-affected cells with p ≥ threshold)")
            .label_style(plot::font(13.0))
            .axis_desc_style(plot::font(13.0))
            .draw()?;
        if spec.fpr_band.len() == spec.points.len() && !spec.fpr_band.is_empty() {
            // The envelope of the pointwise boxes: above and left by (FPR low, TPR high),
            // back below and right by (FPR high, TPR low).
            let upper = spec
                .fpr_band
                .iter()
                .zip(spec.tpr_band)
                .map(|(f, t)| (f.0, t.1));
            let lower = spec
                .fpr_band
                .iter()
                .zip(spec.tpr_band)
                .map(|(f, t)| (f.1, t.0));
            let poly: Vec<(f64, f64)> = std::iter::once((0.0, 0.0))
                .chain(upper)
                .chain([(1.0, 1.0)])
                .chain(lower.rev())
                .collect();
            ch.draw_series([Polygon::new(poly, BAND.filled())])?
                .label(spec.band_label)
                .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], BAND.filled()));
        }
        ch.draw_series(LineSeries::new(
            [(0.0, 0.0), (1.0, 1.0)],
            RGBColor(120, 120, 120).stroke_width(1),
        ))?
        .label("no skill (AUROC 0.5)")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], RGBColor(120, 120, 120)));
        let pts: Vec<(f64, f64)> = std::iter::once((0.0, 0.0))
            .chain(spec.points.iter().copied())
            .chain([(1.0, 1.0)])
            .collect();
        ch.draw_series(LineSeries::new(pts, CURVE.stroke_width(2)))?
            .label(spec.curve_label)
            .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], CURVE.stroke_width(2)));
        ch.draw_series(
            spec.points
                .iter()
                .map(|p| Circle::new(*p, 3, CURVE.filled())),
        )?;
        ch.configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font(plot::font(13.0))
            .background_style(WHITE.mix(0.9))
            .border_style(RGBColor(120, 120, 120))
            .draw()?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_curve_with_its_band_is_drawn() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("roc.png");
        let spec = RocSpec {
            title: "test",
            points: &[(0.0, 0.5), (0.2, 0.9)],
            fpr_band: &[(0.0, 0.05), (0.1, 0.3)],
            tpr_band: &[(0.4, 0.6), (0.85, 0.95)],
            band_label: "band",
            curve_label: "AUROC 0.9",
        };
        roc_png(&p, &spec).unwrap();
        plot::png_ok(&p);
        let empty = RocSpec {
            points: &[],
            ..spec
        };
        assert!(roc_png(&p, &empty).is_err());
    }
}
