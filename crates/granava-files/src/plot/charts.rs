//! Charts: stacked time series sharing a time axis, and x–y charts of several curves with
//! linear or log axes.

use std::path::Path;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::element::Polygon as Poly;
use plotters::prelude::*;

use super::{
    Area, PALETTE, PlotError, Res, font, linear_ticks, log_ticks, rgb, title_band, write_atomic,
};
use granava_core::numfmt::tick;

/// One panel of a time-series figure.
pub struct Series<'a> {
    pub label: &'a str,
    pub unit: &'a str,
    pub values: &'a [f64],
}

/// One curve of an x–y chart.
pub struct Curve<'a> {
    pub label: &'a str,
    pub x: &'a [f64],
    pub y: &'a [f64],
}

fn padded_range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in v.filter(|x| x.is_finite()) {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if lo > hi {
        return (0.0, 1.0);
    }
    if hi - lo <= 1e-12 * hi.abs().max(lo.abs()).max(1e-300) {
        let d = if lo.abs() > 0.0 { lo.abs() * 0.1 } else { 1.0 };
        return (lo - d, hi + d);
    }
    let d = 0.05 * (hi - lo);
    (lo - d, hi + d)
}

/// Runs of consecutive finite points.
fn finite_runs(pts: impl Iterator<Item = (f64, f64)>) -> Vec<Vec<(f64, f64)>> {
    let mut runs = vec![Vec::new()];
    for (x, y) in pts {
        if x.is_finite() && y.is_finite() {
            runs.last_mut().expect("non-empty").push((x, y));
        } else if !runs.last().expect("non-empty").is_empty() {
            runs.push(Vec::new());
        }
    }
    runs.retain(|r| !r.is_empty());
    runs
}

/// Largest font size (≤ `max`) at which `text` fits in `avail` pixels.
fn fit_font(area: &Area, text: &str, max: f64, avail: u32) -> Res<f64> {
    let mut s = max;
    while s > 9.0 && area.estimate_text_size(text, &font(s))?.0 > avail {
        s -= 1.0;
    }
    Ok(s)
}

/// offsets: (circle radius, polygon vertices). A circle has a tiny dummy polygon inside it.
fn marker_shape(kind: usize) -> (i32, Vec<(i32, i32)>) {
    use std::f64::consts::FRAC_PI_2 as Q;
    let (n, rot, r) = match kind % 6 {
        0 => return (5, vec![(0, 0), (1, 0), (0, 1)]),
        1 => (4, Q / 2.0, 6.4),
        2 => (3, Q, 6.5),
        3 => (4, 0.0, 6.5),
        4 => (3, -Q, 6.5),
        _ => (6, 0.0, 5.6),
    };
    let pts = (0..n)
        .map(|i| {
            let a = rot + i as f64 * std::f64::consts::TAU / n as f64;
            ((r * a.cos()).round() as i32, -(r * a.sin()).round() as i32)
        })
        .collect();
    (0, pts)
}

/// A filled, black-edged marker element at `$at` (data or pixel coordinates), behind it a short
/// line when `$legend_line`.
macro_rules! marker_el {
    ($at:expr, $shape:expr, $col:expr, $legend_line:expr) => {{
        let (r, pts): &(i32, Vec<(i32, i32)>) = $shape;
        let mut ring = if *r > 0 { Vec::new() } else { pts.clone() };
        if let Some(&p) = ring.first() {
            ring.push(p);
        }
        let circle_edge = if *r > 0 {
            BLACK.stroke_width(1)
        } else {
            TRANSPARENT.stroke_width(0)
        };
        let line: Vec<(i32, i32)> = if $legend_line {
            vec![(-12, 0), (12, 0)]
        } else {
            Vec::new()
        };
        EmptyElement::at($at)
            + PathElement::new(line, $col.stroke_width(2))
            + Circle::new((0, 0), *r as u32, $col.filled())
            + Circle::new((0, 0), *r as u32, circle_edge)
            + Poly::new(pts.clone(), $col.filled())
            + PathElement::new(ring, BLACK.stroke_width(1))
    }};
}

/// A linear axis with given major (labelled) and minor (grid) ticks.
struct TickAxis {
    lo: f64,
    hi: f64,
    major: Vec<f64>,
    minor: Vec<f64>,
}

impl Ranged for TickAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;
    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        RangedCoordf64::from(self.lo..self.hi).map(v, limit)
    }
    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.minor.clone()
        } else {
            self.major.clone()
        }
    }
    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

/// Ticks (major, minor) in axis space: values for a linear axis, log10 values for a log one.
fn axis_ticks(lo: f64, hi: f64, log: bool) -> (Vec<f64>, Vec<f64>) {
    if log {
        let (major, minor) = log_ticks(10f64.powf(lo), 10f64.powf(hi));
        (
            major.into_iter().map(f64::log10).collect(),
            minor.into_iter().map(f64::log10).collect(),
        )
    } else {
        let major = linear_ticks(lo, hi, 8);
        let minor = linear_ticks(lo, hi, 40);
        (major, minor)
    }
}

/// Axis range in axis space from the data, or an error message.
fn axis_range(v: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    if log {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for x in v.filter(|x| x.is_finite() && *x > 0.0) {
            lo = lo.min(x);
            hi = hi.max(x);
        }
        if lo > hi {
            return (0.0, 1.0);
        }
        let (a, b) = (lo.log10(), hi.log10());
        if b - a < 1e-9 {
            return (a - 0.5, b + 0.5);
        }
        let d = 0.04 * (b - a);
        (a - d, b + d)
    } else {
        let (lo, hi) = padded_range(v);
        (lo, hi)
    }
}

// ---------------------------------------------------------------------------------------------
// Time series
// ---------------------------------------------------------------------------------------------

const PANEL_H: u32 = 210;
const TS_XLAB: u32 = 55;

/// Stacked panels, one per series, sharing the time axis.
pub fn timeseries_png(
    path: &Path,
    title: &str,
    t_s: &[f64],
    panels: &[Series],
) -> Result<(), PlotError> {
    if panels.is_empty() {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            msg: "no series".into(),
        });
    }
    let n = panels.len() as u32;
    let size = (1200, 50 + n * PANEL_H + TS_XLAB + 10);
    let t_range = time_range(t_s);
    write_atomic(path, size, |root| {
        let body = title_band(root, title)?;
        let (_, yr) = body.get_pixel_range();
        let last_h = (yr.end - yr.start) as u32 - (n - 1) * PANEL_H;
        for (k, (s, area)) in panels.iter().zip(&panel_areas(&body, n)).enumerate() {
            let last = k + 1 == panels.len();
            let plot_h = if last { last_h - TS_XLAB } else { PANEL_H } - 16;
            time_panel(area, k, s, t_s, t_range, last, plot_h)?;
        }
        Ok(())
    })
}

/// The finite range of the times (padded when they are all equal or none is finite).
fn time_range(t_s: &[f64]) -> (f64, f64) {
    let (lo, hi) = padded_range(t_s.iter().copied());
    let finite = || t_s.iter().copied().filter(|v| v.is_finite());
    match (finite().reduce(f64::min), finite().reduce(f64::max)) {
        (Some(a), Some(b)) if b > a => (a, b),
        _ => (lo, hi),
    }
}

/// `n` panels of `PANEL_H` pixels stacked in `body`, the last taking what is left.
fn panel_areas<'a>(body: &Area<'a>, n: u32) -> Vec<Area<'a>> {
    let mut rest = body.clone();
    let mut areas = Vec::new();
    for k in 0..n {
        if k + 1 < n {
            let (a, b) = rest.split_vertically(PANEL_H);
            areas.push(a);
            rest = b;
        } else {
            areas.push(rest.clone());
        }
    }
    areas
}

/// Panel `k`: the series `s` against `t_s` over `(t0, t1)`, the time axis labelled on the
/// `last` one only; `plot_h` is the height available to the y label.
fn time_panel(
    area: &Area,
    k: usize,
    s: &Series,
    t_s: &[f64],
    (t0, t1): (f64, f64),
    last: bool,
    plot_h: u32,
) -> Res {
    let ydesc = if s.unit.is_empty() {
        s.label.to_string()
    } else {
        format!("{} ({})", s.label, s.unit)
    };
    let dsize = fit_font(area, &ydesc, 15.0, plot_h)?;
    let m = s.values.len().min(t_s.len());
    let (ylo, yhi) = padded_range(s.values[..m].iter().copied());
    let mut chart = ChartBuilder::on(area)
        .margin_top(8)
        .margin_bottom(8)
        .margin_left(10)
        .margin_right(30)
        .x_label_area_size(if last { TS_XLAB } else { 0 })
        .y_label_area_size(100)
        .build_cartesian_2d(t0..t1, ylo..yhi)?;
    let mut mesh = chart.configure_mesh();
    mesh.x_labels(12)
        .y_labels(6)
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .label_style(font(14.0))
        .axis_desc_style(font(dsize))
        .light_line_style(RGBColor(244, 244, 244))
        .bold_line_style(RGBColor(205, 205, 205))
        .y_desc(&ydesc);
    if last {
        mesh.x_desc("time (s)");
    }
    mesh.draw()?;
    let c = rgb(PALETTE[k % PALETTE.len()]);
    let runs = finite_runs(t_s[..m].iter().copied().zip(s.values[..m].iter().copied()));
    if runs.is_empty() {
        chart.draw_series(std::iter::once(Text::new(
            "no data",
            (t0 + 0.02 * (t1 - t0), ylo + 0.5 * (yhi - ylo)),
            font(15.0),
        )))?;
    }
    for r in runs {
        if r.len() == 1 {
            chart.draw_series(std::iter::once(Circle::new(r[0], 3, c.filled())))?;
        } else {
            chart.draw_series(LineSeries::new(r, c.stroke_width(2)))?;
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// x–y charts
// ---------------------------------------------------------------------------------------------

/// An x–y chart: its title, axis labels, axis kinds and curves.
pub struct XySpec<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    /// Log x axis (non-positive x are dropped).
    pub log_x: bool,
    /// Log y axis (non-positive y are dropped).
    pub log_y: bool,
    pub curves: &'a [Curve<'a>],
}

type XyChart<'c, 'b> = ChartContext<'c, BitMapBackend<'b>, Cartesian2d<TickAxis, TickAxis>>;

/// Writes the x–y chart `spec` to `path`: the curves with distinct colours and markers, and a
/// legend in the emptiest corner.
pub fn xy_png(path: &Path, spec: &XySpec) -> Result<(), PlotError> {
    let (log_x, log_y) = (spec.log_x, spec.log_y);
    let curves = spec.curves;
    let to_axis = |log: bool| {
        move |v: f64| {
            if log {
                if v > 0.0 { v.log10() } else { f64::NAN }
            } else {
                v
            }
        }
    };
    let (tx, ty) = (to_axis(log_x), to_axis(log_y));
    let xr = axis_range(curves.iter().flat_map(|c| c.x.iter().copied()), log_x);
    let yr = axis_range(curves.iter().flat_map(|c| c.y.iter().copied()), log_y);
    // The curves in axis space.
    let data: Vec<Vec<(f64, f64)>> = curves
        .iter()
        .map(|c| {
            c.x.iter()
                .zip(c.y)
                .map(|(&x, &y)| (tx(x), ty(y)))
                .collect::<Vec<_>>()
        })
        .collect();
    write_atomic(path, (1100, 760), |root| {
        let body = title_band(root, spec.title)?;
        let mut chart = xy_axes(&body, spec, xr, yr)?;
        let corner = emptiest_corner(&data, xr, yr);
        for (k, (c, pts)) in curves.iter().zip(&data).enumerate() {
            xy_curve(&mut chart, k, curves.len(), c.label, pts)?;
        }
        if !curves.is_empty() {
            chart
                .configure_series_labels()
                .position(corner)
                .margin(12)
                .legend_area_size(34)
                .label_font(font(15.0))
                .background_style(WHITE.mix(0.9))
                .border_style(RGBColor(120, 120, 120))
                .draw()?;
        }
        Ok(())
    })
}

/// The chart's axes over the axis-space ranges `(x0, x1)` and `(y0, y1)`, labelled in data
/// values.
fn xy_axes<'c, 'b>(
    body: &'c Area<'b>,
    spec: &XySpec,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> Res<XyChart<'c, 'b>> {
    let (log_x, log_y) = (spec.log_x, spec.log_y);
    let (xmaj, xmin) = axis_ticks(x0, x1, log_x);
    let (ymaj, ymin) = axis_ticks(y0, y1, log_y);
    let xs = TickAxis {
        lo: x0,
        hi: x1,
        major: xmaj,
        minor: xmin,
    };
    let ys = TickAxis {
        lo: y0,
        hi: y1,
        major: ymaj,
        minor: ymin,
    };
    let mut chart = ChartBuilder::on(body)
        .margin(12)
        .margin_right(30)
        .x_label_area_size(60)
        .y_label_area_size(100)
        .build_cartesian_2d(xs, ys)?;
    let fx = move |v: &f64| tick(if log_x { 10f64.powf(*v) } else { *v });
    let fy = move |v: &f64| tick(if log_y { 10f64.powf(*v) } else { *v });
    let ysize = fit_font(body, spec.y_label, 16.0, 600)?;
    chart
        .configure_mesh()
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .label_style(font(15.0))
        .axis_desc_style(font(ysize))
        .light_line_style(RGBColor(238, 238, 238))
        .bold_line_style(RGBColor(200, 200, 200))
        .x_desc(spec.x_label)
        .y_desc(spec.y_label)
        .draw()?;
    Ok(chart)
}

/// The corner of the chart with the fewest data points, for the legend.
fn emptiest_corner(
    data: &[Vec<(f64, f64)>],
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> SeriesLabelPosition {
    let (mut corner, mut best) = (0usize, usize::MAX);
    for (k, (cx, cy)) in [(1, 1), (0, 1), (1, 0), (0, 0)].into_iter().enumerate() {
        let n = data
            .iter()
            .flatten()
            .filter(|(x, y)| {
                let (u, v) = ((x - x0) / (x1 - x0), (y - y0) / (y1 - y0));
                let inx = if cx == 1 { u > 0.55 } else { u < 0.45 };
                let iny = if cy == 1 { v > 0.6 } else { v < 0.4 };
                inx && iny
            })
            .count();
        if n < best {
            (corner, best) = (k, n);
        }
    }
    match corner {
        0 => SeriesLabelPosition::UpperRight,
        1 => SeriesLabelPosition::UpperLeft,
        2 => SeriesLabelPosition::LowerRight,
        _ => SeriesLabelPosition::LowerLeft,
    }
}

/// Curve `k` of `n`: lines through its finite runs, markers (thinned on long curves, staggered
/// between curves so that they do not hide each other) and its legend entry.
fn xy_curve<'c, 'b: 'c>(
    chart: &mut XyChart<'c, 'b>,
    k: usize,
    n: usize,
    label: &str,
    pts: &[(f64, f64)],
) -> Res {
    let col = rgb(PALETTE[k % PALETTE.len()]);
    let runs = finite_runs(pts.iter().copied());
    for r in &runs {
        if r.len() > 1 {
            chart.draw_series(LineSeries::new(r.iter().copied(), col.stroke_width(2)))?;
        }
    }
    let finite: Vec<(f64, f64)> = runs.into_iter().flatten().collect();
    let every = if finite.len() <= 40 {
        1
    } else {
        finite.len().div_ceil(25)
    };
    let offset = if every > 1 {
        (k * every / n.max(1)) % every
    } else {
        0
    };
    let shape = marker_shape(k);
    let pts = finite
        .iter()
        .enumerate()
        .filter(|(i, _)| i % every == offset);
    chart
        .draw_series(pts.map(|(_, &p)| marker_el!(p, &shape, col, false)))?
        .label(label)
        .legend(move |(x, y)| marker_el!((x, y), &shape, col, true));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::png_ok;

    fn spec<'a>(title: &'a str, log_x: bool, log_y: bool, curves: &'a [Curve<'a>]) -> XySpec<'a> {
        XySpec {
            title,
            x_label: "x (-)",
            y_label: "y (-)",
            log_x,
            log_y,
            curves,
        }
    }

    #[test]
    fn timeseries_and_xy_render() {
        let dir = tempfile::tempdir().unwrap();
        let t: Vec<f64> = (0..500).map(|k| k as f64 * 0.2).collect();
        let v: Vec<f64> = t.iter().map(|t| 40.0 * (t / 30.0).sin().abs()).collect();
        let mut m: Vec<f64> = t.iter().map(|t| 1e5 * (1.0 - (-t / 10.0).exp())).collect();
        m[100] = f64::NAN;
        let nan = vec![f64::NAN; 500];
        let p = dir.path().join("ts.png");
        let panels = [
            Series {
                label: "max speed",
                unit: "m/s",
                values: &v,
            },
            Series {
                label: "moving mass",
                unit: "kg",
                values: &m,
            },
            Series {
                label: "all NaN",
                unit: "",
                values: &nan,
            },
        ];
        timeseries_png(&p, "Time series", &t, &panels).unwrap();
        png_ok(&p);

        let x: Vec<f64> = (1..60).map(|k| k as f64).collect();
        let y1: Vec<f64> = x.iter().map(|x| x * x).collect();
        let y2: Vec<f64> = x.iter().map(|x| 100.0 * x.sqrt()).collect();
        let y3 = [0.0, -1.0, f64::NAN];
        let p = dir.path().join("xy.png");
        let curves = [
            Curve {
                label: "quadratic",
                x: &x,
                y: &y1,
            },
            Curve {
                label: "square root",
                x: &x,
                y: &y2,
            },
            Curve {
                label: "junk",
                x: &x[..3],
                y: &y3,
            },
        ];
        xy_png(&p, &spec("Curves", false, false, &curves)).unwrap();
        png_ok(&p);
        let p = dir.path().join("xy_log.png");
        xy_png(&p, &spec("Curves, log–log", true, true, &curves)).unwrap();
        png_ok(&p);
        let p = dir.path().join("xy_empty.png");
        xy_png(&p, &spec("Nothing", true, false, &[])).unwrap();
        assert!(p.exists());
        assert!(matches!(
            timeseries_png(&dir.path().join("none.png"), "x", &t, &[]),
            Err(PlotError::Data { .. })
        ));
    }
}
