//! PNG figures: hazard maps over a hillshade, stacked time series and generic x–y charts.
//!
//! Text is rendered with the embedded DejaVu Sans font (no system fonts needed). Every file is
//! written atomically: drawn to a temporary name in the target directory, then renamed.

use std::error::Error;
use std::path::{Path, PathBuf};
use std::sync::Once;
use std::sync::atomic::{AtomicUsize, Ordering};

use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::element::Polygon as Poly;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};

use crate::terrain::{Polygon, Polyline, Raster, hillshade};

/// Failure to produce a figure; every variant names the output path.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: drawing failed: {msg}")]
    Draw { path: PathBuf, msg: String },
    #[error("{path}: nothing to plot: {msg}")]
    Data { path: PathBuf, msg: String },
}

/// The field shown in colour on a map.
pub struct MapLayer<'a> {
    pub field: &'a Raster<f64>,
    /// Colour-bar label, e.g. "peak pressure (kPa)".
    pub label: &'a str,
    pub log_scale: bool,
    /// Values `<=` this (and NaN) are transparent.
    pub min_visible: f64,
}

/// Vector data drawn as outlines on a map, with one legend entry.
pub struct Overlay<'a> {
    pub polygons: &'a [Polygon],
    pub lines: &'a [Polyline],
    pub points: &'a [(f64, f64)],
    pub color: (u8, u8, u8),
    pub label: &'a str,
}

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

pub(crate) type Res<T = ()> = Result<T, Box<dyn Error>>;
pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

const FONT: &str = "sans-serif";

fn ensure_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let _ = register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
    });
}

pub(crate) fn font(size: f64) -> TextStyle<'static> {
    TextStyle::from((FONT, size).into_font()).color(&BLACK)
}

fn bold(size: f64) -> TextStyle<'static> {
    TextStyle::from((FONT, size, FontStyle::Bold).into_font()).color(&BLACK)
}

fn rgb(c: (u8, u8, u8)) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

/// Renders into a temporary PNG next to `path`, then renames it into place.
pub(crate) fn write_atomic(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area) -> Res,
) -> Result<(), PlotError> {
    ensure_fonts();
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let io = |source| PlotError::Io {
        path: path.to_path_buf(),
        source,
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(io)?;
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "plot".into());
    let ext = path
        .extension()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "png".into());
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let tmp = dir.join(format!(".{stem}.{}-{n}.tmp.{ext}", std::process::id()));
    let result = (|| -> Res {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(PlotError::Draw {
            path: path.to_path_buf(),
            msg: e.to_string(),
        });
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
}

// ---------------------------------------------------------------------------------------------
// Numbers, ticks and colours
// ---------------------------------------------------------------------------------------------

/// A "nice" step (1, 2 or 5 × 10^k) near `raw`.
fn nice_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let p = 10f64.powf(raw.log10().floor());
    let m = raw / p;
    p * if m < 1.5 {
        1.0
    } else if m < 3.5 {
        2.0
    } else if m < 7.5 {
        5.0
    } else {
        10.0
    }
}

/// About `n` round ticks inside [lo, hi].
fn linear_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let step = nice_step((hi - lo) / n.max(1) as f64);
    let eps = step * 1e-9;
    let mut v = (lo / step - 1e-9).ceil() * step;
    let mut out = Vec::new();
    while v <= hi + eps && out.len() < 100 {
        out.push(if v.abs() < eps { 0.0 } else { v });
        v += step;
    }
    out
}

/// Major (labelled) and minor ticks for a log axis over [lo, hi] (both > 0).
fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let (k0, k1) = (
        (lo.log10() - 1e-9).floor() as i32,
        (hi.log10() + 1e-9).ceil() as i32,
    );
    let inside = |v: f64| v >= lo * (1.0 - 1e-9) && v <= hi * (1.0 + 1e-9);
    let with = |mults: &[f64]| -> Vec<f64> {
        (k0..=k1)
            .flat_map(|k| mults.iter().map(move |m| m * 10f64.powi(k)))
            .filter(|&v| inside(v))
            .collect()
    };
    let minor = with(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
    let mut major = with(&[1.0]);
    if major.len() > 8 {
        let every = major.len().div_ceil(8);
        major = major
            .into_iter()
            .enumerate()
            .filter(|(i, _)| i % every == 0)
            .map(|(_, v)| v)
            .collect();
    }
    if major.len() < 3 {
        major = with(&[1.0, 2.0, 5.0]);
    }
    if major.len() < 2 {
        major = minor.clone();
    }
    if major.len() < 2 {
        major = linear_ticks(lo, hi, 4)
            .into_iter()
            .filter(|&v| v > 0.0)
            .collect();
    }
    (major, minor)
}

/// Compact tick label: up to 3 significant digits, no trailing zeros.
pub(crate) fn fmt_num(v: f64) -> String {
    if !v.is_finite() {
        return "NaN".into();
    }
    let a = v.abs();
    if a < 1e-12 {
        return "0".into();
    }
    if !(1e-3..1e6).contains(&a) {
        let s = format!("{v:.1e}");
        return s.replace(".0e", "e");
    }
    let dec = (2 - a.log10().floor() as i32).clamp(0, 6) as usize;
    let s = format!("{v:.dec$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Light yellow → orange → red → purple → dark (a reversed "magma" segment).
const CMAP: [[u8; 3]; 9] = [
    [254, 206, 145],
    [254, 159, 109],
    [247, 112, 92],
    [222, 73, 104],
    [183, 55, 121],
    [140, 41, 129],
    [100, 26, 128],
    [59, 15, 112],
    [30, 12, 70],
];

fn cmap(t: f64) -> [u8; 3] {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let s = t * (CMAP.len() - 1) as f64;
    let k = (s.floor() as usize).min(CMAP.len() - 2);
    let f = s - k as f64;
    let (a, b) = (CMAP[k], CMAP[k + 1]);
    std::array::from_fn(|c| (a[c] as f64 + f * (b[c] as f64 - a[c] as f64)).round() as u8)
}

/// Distinct colours for curves (Tableau 10).
const PALETTE: [(u8, u8, u8); 10] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
];

/// Colours for iso-lines of the field, chosen to stand out against [`CMAP`] and grey.
const CONTOUR_COLORS: [(u8, u8, u8); 5] = [
    (0, 0, 0),
    (0, 90, 255),
    (0, 170, 160),
    (30, 150, 30),
    (255, 255, 255),
];

/// How field values map to [0, 1].
struct Scale {
    lo: f64,
    hi: f64,
    log: bool,
}

impl Scale {
    fn norm(&self, v: f64) -> f64 {
        if self.log {
            (v.max(self.lo).log10() - self.lo.log10()) / (self.hi.log10() - self.lo.log10())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        }
    }
    fn ticks(&self) -> Vec<f64> {
        if self.log {
            log_ticks(self.lo, self.hi).0
        } else {
            linear_ticks(self.lo, self.hi, 5)
        }
    }
}

/// Colour range of the visible values, or `None` when nothing is visible.
fn field_scale(layer: &MapLayer) -> Option<Scale> {
    let (mut dmin, mut dmax) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in layer.field.data.iter().filter(|v| is_visible(**v, layer)) {
        dmin = dmin.min(*v);
        dmax = dmax.max(*v);
    }
    if dmin > dmax {
        return None;
    }
    if layer.log_scale {
        let mut lo = if layer.min_visible > 0.0 && layer.min_visible.is_finite() {
            layer.min_visible
        } else {
            dmin
        };
        lo = lo.max(dmax * 1e-6);
        let hi = if dmax > lo * 1.0001 { dmax } else { lo * 10.0 };
        Some(Scale { lo, hi, log: true })
    } else {
        let lo = if layer.min_visible.is_finite() && layer.min_visible >= 0.0 {
            layer.min_visible
        } else {
            dmin
        };
        let hi = if dmax > lo {
            dmax
        } else {
            lo + lo.abs().max(1.0)
        };
        Some(Scale { lo, hi, log: false })
    }
}

fn is_visible(v: f64, layer: &MapLayer) -> bool {
    v.is_finite() && v > layer.min_visible && !(layer.log_scale && v <= 0.0)
}

// ---------------------------------------------------------------------------------------------
// Geometry helpers
// ---------------------------------------------------------------------------------------------

type Seg = [(f64, f64); 2];

/// Iso-line segments of `r` at `level` by marching squares over cell centres (NaN corners skip).
fn iso_segments(r: &Raster<f64>, level: f64) -> Vec<Seg> {
    let g = &r.geom;
    let mut out = Vec::new();
    if g.ncols < 2 || g.nrows < 2 || !level.is_finite() {
        return out;
    }
    for j in 0..g.nrows - 1 {
        for i in 0..g.ncols - 1 {
            let v = [
                r.get(i, j),
                r.get(i + 1, j),
                r.get(i + 1, j + 1),
                r.get(i, j + 1),
            ];
            if v.iter().any(|x| !x.is_finite()) {
                continue;
            }
            let above = v.map(|x| x >= level);
            if above.iter().all(|&a| a) || above.iter().all(|&a| !a) {
                continue;
            }
            let (x0, y0) = g.center(i, j);
            let c = g.cell;
            let corner = [(x0, y0), (x0 + c, y0), (x0 + c, y0 + c), (x0, y0 + c)];
            // Edges: 0 bottom (0-1), 1 right (1-2), 2 top (3-2), 3 left (0-3).
            let ends = [(0, 1), (1, 2), (3, 2), (0, 3)];
            let cross = |e: usize| {
                let (a, b) = ends[e];
                let t = ((level - v[a]) / (v[b] - v[a])).clamp(0.0, 1.0);
                (
                    corner[a].0 + t * (corner[b].0 - corner[a].0),
                    corner[a].1 + t * (corner[b].1 - corner[a].1),
                )
            };
            let edges: Vec<usize> = (0..4)
                .filter(|&e| above[ends[e].0] != above[ends[e].1])
                .collect();
            if edges.len() == 2 {
                out.push([cross(edges[0]), cross(edges[1])]);
            } else if edges.len() == 4 {
                let centre_above = (v.iter().sum::<f64>() / 4.0) >= level;
                if above[0] == centre_above {
                    out.push([cross(0), cross(1)]);
                    out.push([cross(2), cross(3)]);
                } else {
                    out.push([cross(0), cross(3)]);
                    out.push([cross(1), cross(2)]);
                }
            }
        }
    }
    out
}

/// Anti-aliased (Wu) line into an RGB buffer; coordinates in pixels, pixel centres at integers.
fn aa_line(
    buf: &mut [u8],
    (w, h): (usize, usize),
    a: (f64, f64),
    b: (f64, f64),
    col: [u8; 3],
    alpha: f64,
) {
    let mut plot = |x: i64, y: i64, cov: f64| {
        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h && cov > 0.0 {
            let o = (y as usize * w + x as usize) * 3;
            let t = (alpha * cov).min(1.0);
            for c in 0..3 {
                buf[o + c] = (buf[o + c] as f64 * (1.0 - t) + col[c] as f64 * t).round() as u8;
            }
        }
    };
    let steep = (b.1 - a.1).abs() > (b.0 - a.0).abs();
    let (mut p, mut q) = if steep {
        ((a.1, a.0), (b.1, b.0))
    } else {
        (a, b)
    };
    if p.0 > q.0 {
        std::mem::swap(&mut p, &mut q);
    }
    let dx = q.0 - p.0;
    let grad = if dx > 1e-12 { (q.1 - p.1) / dx } else { 0.0 };
    let (xs, xe) = (p.0.ceil() as i64, q.0.floor() as i64);
    for x in xs..=xe {
        let y = p.1 + grad * (x as f64 - p.0);
        let (yi, f) = (y.floor() as i64, y - y.floor());
        if steep {
            plot(yi, x, 1.0 - f);
            plot(yi + 1, x, f);
        } else {
            plot(x, yi, 1.0 - f);
            plot(x, yi + 1, f);
        }
    }
}

/// Liang–Barsky clip of a segment to the box (x0, y0, x1, y1).
fn clip(s: Seg, b: (f64, f64, f64, f64)) -> Option<Seg> {
    let [(ax, ay), (bx, by)] = s;
    let (dx, dy) = (bx - ax, by - ay);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, ax - b.0),
        (dx, b.2 - ax),
        (-dy, ay - b.1),
        (dy, b.3 - ay),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    if t0 > t1 || !(ax.is_finite() && ay.is_finite() && bx.is_finite() && by.is_finite()) {
        return None;
    }
    Some([(ax + t0 * dx, ay + t0 * dy), (ax + t1 * dx, ay + t1 * dy)])
}

/// Splits a polyline into runs of points inside the box (clipped at the border).
fn clip_path(pts: &[(f64, f64)], closed: bool, b: (f64, f64, f64, f64)) -> Vec<Vec<(f64, f64)>> {
    let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let n = pts.len();
    let m = if closed && n > 2 {
        n
    } else {
        n.saturating_sub(1)
    };
    for k in 0..m {
        let s = [pts[k], pts[(k + 1) % n]];
        match clip(s, b) {
            Some([p, q]) => {
                if cur.last() != Some(&p) {
                    if cur.len() > 1 {
                        runs.push(std::mem::take(&mut cur));
                    }
                    cur.clear();
                    cur.push(p);
                }
                cur.push(q);
            }
            None => {
                if cur.len() > 1 {
                    runs.push(std::mem::take(&mut cur));
                }
                cur.clear();
            }
        }
    }
    if cur.len() > 1 {
        runs.push(cur);
    }
    runs
}

fn contour_step(relief: f64) -> f64 {
    match relief {
        r if r > 1500.0 => 100.0,
        r if r > 300.0 => 50.0,
        r if r > 120.0 => 20.0,
        r if r > 40.0 => 10.0,
        _ => 5.0,
    }
}

/// "peak pressure (kPa)" at level 30 → "30 kPa"; a label without a unit → "label = 30".
fn level_text(label: &str, level: f64) -> String {
    match (label.rfind('('), label.trim_end().strip_suffix(')')) {
        (Some(k), Some(_)) => {
            let unit = label[k + 1..].trim_end().trim_end_matches(')').trim();
            format!("{} {unit}", fmt_num(level))
        }
        _ => format!("{label} = {}", fmt_num(level)),
    }
}

// ---------------------------------------------------------------------------------------------
// Maps
// ---------------------------------------------------------------------------------------------

/// Map of `layer` over a grey hillshade of `dem` (north up, cropped to the finite DEM), with
/// elevation contours, iso-lines of the field at `contours`, overlays, a colour bar, a legend,
/// a scale bar and a north arrow.
pub fn map_png(
    path: &Path,
    title: &str,
    dem: &Raster<f64>,
    layer: &MapLayer,
    overlays: &[Overlay],
    contours: &[f64],
) -> Result<(), PlotError> {
    map_png_range(path, title, dem, layer, overlays, contours, None)
}

/// [`map_png`] with the colour scale fixed to `range` (lo, hi) when given, e.g. (0, 100) for
/// probabilities in percent, instead of the range of the visible values.
pub fn map_png_range(
    path: &Path,
    title: &str,
    dem: &Raster<f64>,
    layer: &MapLayer,
    overlays: &[Overlay],
    contours: &[f64],
    range: Option<(f64, f64)>,
) -> Result<(), PlotError> {
    let g = &dem.geom;
    if g.is_empty() || dem.data.len() != g.len() || g.cell.is_nan() || g.cell <= 0.0 {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            msg: "empty or malformed DEM".into(),
        });
    }
    if layer.field.data.len() != layer.field.geom.len() {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            msg: "malformed field raster".into(),
        });
    }
    // Extent: bounding box of finite DEM cells (whole grid when there is none).
    let (mut i0, mut i1, mut j0, mut j1) = (usize::MAX, 0, usize::MAX, 0);
    for j in 0..g.nrows {
        for i in 0..g.ncols {
            if dem.get(i, j).is_finite() {
                (i0, i1, j0, j1) = (i0.min(i), i1.max(i), j0.min(j), j1.max(j));
            }
        }
    }
    if i0 == usize::MAX {
        (i0, i1, j0, j1) = (0, g.ncols - 1, 0, g.nrows - 1);
    }
    let ext = (
        g.x_min + i0 as f64 * g.cell,
        g.y_min + j0 as f64 * g.cell,
        g.x_min + (i1 + 1) as f64 * g.cell,
        g.y_min + (j1 + 1) as f64 * g.cell,
    );
    let aspect = (ext.3 - ext.1) / (ext.2 - ext.0);

    // Layout (pixels).
    const TITLE_H: u32 = 50;
    const PANEL_W: u32 = 280;
    const YLAB: u32 = 92;
    const XLAB: u32 = 58;
    const M: u32 = 12;
    let (mut pw, mut ph) = (900.0, 900.0 * aspect);
    if ph > 1000.0 {
        ph = 1000.0;
        pw = ph / aspect;
    }
    let (pw, ph) = (pw.round().max(1.0) as u32, ph.round().max(1.0) as u32);
    let left_w = M + YLAB + pw + M;
    let map_h = M + ph + XLAB;
    // Side panel height: label, colour bar, legend entries, north arrow and scale bar.
    let bar_h = (ph as f64 * 0.5).clamp(200.0, 340.0) as u32;
    let panel_h = M + 30 + bar_h + 50 + 24 * (overlays.len() + contours.len()) as u32 + 42 + 135;
    let size = (left_w + PANEL_W, TITLE_H + (map_h + 10).max(panel_h));

    let scale = field_scale(layer).map(|sc| match range {
        Some((lo, hi)) if hi > lo => Scale {
            lo,
            hi,
            log: sc.log,
        },
        _ => sc,
    });
    let title = if scale.is_none() {
        format!("{title} (no values above threshold)")
    } else {
        title.to_string()
    };

    write_atomic(path, size, |root| {
        title_band(root, &title)?;
        let (_, body) = root.split_vertically(TITLE_H);
        let (map_area, panel) = body.split_horizontally(left_w);
        let (map_area, _) = map_area.split_vertically(map_h);
        let mut chart = ChartBuilder::on(&map_area)
            .margin_top(M)
            .margin_left(M)
            .margin_right(M)
            .x_label_area_size(XLAB)
            .y_label_area_size(YLAB)
            .build_cartesian_2d(ext.0..ext.2, ext.1..ext.3)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(7)
            .y_labels(7)
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style(font(14.0))
            .axis_desc_style(font(15.0))
            .x_desc("x (m)")
            .y_desc("y (m)")
            .draw()?;
        let (xr, yr) = chart.plotting_area().get_pixel_range();
        let (w, h) = (
            (xr.end - xr.start).max(1) as usize,
            (yr.end - yr.start).max(1) as usize,
        );

        // Raster image: hillshade (white where NaN) with the field blended on top.
        let shade = hillshade(dem);
        let grey: Vec<u8> = dem
            .data
            .iter()
            .zip(&shade)
            .map(|(z, s)| {
                if z.is_finite() {
                    (255.0 * (0.30 + 0.70 * s.clamp(0.0, 1.0))).round() as u8
                } else {
                    255
                }
            })
            .collect();
        let fg = &layer.field.geom;
        let fcol: Vec<Option<[u8; 3]>> = match &scale {
            Some(sc) => layer
                .field
                .data
                .iter()
                .map(|&v| is_visible(v, layer).then(|| cmap(sc.norm(v))))
                .collect(),
            None => vec![None; fg.len()],
        };
        let px_x: Vec<f64> = (0..w)
            .map(|p| ext.0 + (p as f64 + 0.5) / w as f64 * (ext.2 - ext.0))
            .collect();
        let px_y: Vec<f64> = (0..h)
            .map(|p| ext.3 - (p as f64 + 0.5) / h as f64 * (ext.3 - ext.1))
            .collect();
        let idx = |x: f64, n: usize, x0: f64, c: f64| {
            let f = ((x - x0) / c).floor();
            (f >= 0.0 && f < n as f64).then_some(f as usize)
        };
        let dcol: Vec<Option<usize>> = px_x
            .iter()
            .map(|&x| idx(x, g.ncols, g.x_min, g.cell))
            .collect();
        let drow: Vec<Option<usize>> = px_y
            .iter()
            .map(|&y| idx(y, g.nrows, g.y_min, g.cell))
            .collect();
        let fcolx: Vec<Option<usize>> = px_x
            .iter()
            .map(|&x| idx(x, fg.ncols, fg.x_min, fg.cell))
            .collect();
        let frow: Vec<Option<usize>> = px_y
            .iter()
            .map(|&y| idx(y, fg.nrows, fg.y_min, fg.cell))
            .collect();
        const ALPHA: f64 = 0.80;
        let mut buf = vec![255u8; w * h * 3];
        for py in 0..h {
            for px in 0..w {
                let base = match (dcol[px], drow[py]) {
                    (Some(i), Some(j)) => grey[g.idx(i, j)],
                    _ => 255,
                } as f64;
                let mut c = [base; 3];
                if let (Some(i), Some(j)) = (fcolx[px], frow[py])
                    && let Some(fc) = fcol[fg.idx(i, j)]
                {
                    c = std::array::from_fn(|k| ALPHA * fc[k] as f64 + (1.0 - ALPHA) * base);
                }
                let o = (py * w + px) * 3;
                for k in 0..3 {
                    buf[o + k] = c[k].round() as u8;
                }
            }
        }
        // Elevation contours, anti-aliased into the image; every fifth one darker.
        let (zmin, zmax) = (dem.min_finite(), dem.max_finite());
        let step = contour_step(zmax.unwrap_or(0.0) - zmin.unwrap_or(0.0));
        if let (Some(zmin), Some(zmax)) = (zmin, zmax) {
            let to_px = |(x, y): (f64, f64)| {
                (
                    (x - ext.0) / (ext.2 - ext.0) * w as f64 - 0.5,
                    (ext.3 - y) / (ext.3 - ext.1) * h as f64 - 0.5,
                )
            };
            let mut k = (zmin / step).ceil() as i64;
            while k as f64 * step <= zmax {
                let alpha = if k % 5 == 0 { 0.75 } else { 0.4 };
                for [a, b] in iso_segments(dem, k as f64 * step) {
                    aa_line(&mut buf, (w, h), to_px(a), to_px(b), [50, 40, 30], alpha);
                }
                k += 1;
            }
        }
        let img = BitMapElement::with_owned_buffer((ext.0, ext.3), (w as u32, h as u32), buf)
            .ok_or("image buffer size mismatch")?;
        chart.draw_series(std::iter::once(img))?;

        // Field iso-lines.
        for (k, &level) in contours.iter().enumerate() {
            let style =
                ShapeStyle::from(&rgb(CONTOUR_COLORS[k % CONTOUR_COLORS.len()])).stroke_width(2);
            let segs = iso_segments(layer.field, level);
            chart.draw_series(
                segs.into_iter()
                    .filter_map(|s| clip(s, ext))
                    .map(|s| PathElement::new(s.to_vec(), style)),
            )?;
        }

        // Overlays.
        for ov in overlays {
            let style = ShapeStyle::from(&rgb(ov.color)).stroke_width(2);
            let mut paths = Vec::new();
            for p in ov.polygons {
                for ring in &p.rings {
                    paths.extend(clip_path(ring, true, ext));
                }
            }
            for l in ov.lines {
                paths.extend(clip_path(&l.points, false, ext));
            }
            chart.draw_series(paths.into_iter().map(|p| PathElement::new(p, style)))?;
            let inside = ov
                .points
                .iter()
                .filter(|(x, y)| *x >= ext.0 && *x <= ext.2 && *y >= ext.1 && *y <= ext.3);
            chart.draw_series(inside.map(|&(x, y)| {
                EmptyElement::at((x, y))
                    + Circle::new((0, 0), 5, rgb(ov.color).filled())
                    + Circle::new((0, 0), 5, BLACK.stroke_width(1))
            }))?;
        }

        // Side panel: colour bar, legend, scale bar, north arrow.
        let (pxr, _) = panel.get_pixel_range();
        let x0 = pxr.start + 10;
        let pw_avail = (pxr.end - x0 - 12).max(50) as u32;
        let mut y = TITLE_H as i32 + M as i32;
        let mut lsize = 16.0;
        while lsize > 10.0 && root.estimate_text_size(layer.label, &bold(lsize))?.0 > pw_avail {
            lsize -= 1.0;
        }
        root.draw_text(layer.label, &bold(lsize), (x0, y))?;
        y += 30;
        if let Some(sc) = &scale {
            let bar_h = bar_h as i32;
            let (bx, bw) = (x0 + 6, 28);
            for k in 0..bar_h {
                let t = 1.0 - (k as f64 + 0.5) / bar_h as f64;
                let c = cmap(t);
                // Shown as it appears on the map: blended over a mid-grey hillshade.
                let c = c.map(|v| (ALPHA * v as f64 + (1.0 - ALPHA) * 210.0).round() as u8);
                root.draw(&Rectangle::new(
                    [(bx, y + k), (bx + bw, y + k + 1)],
                    RGBColor(c[0], c[1], c[2]).filled(),
                ))?;
            }
            root.draw(&Rectangle::new(
                [(bx, y), (bx + bw, y + bar_h)],
                BLACK.stroke_width(1),
            ))?;
            for v in sc.ticks() {
                let t = sc.norm(v);
                if !(-1e-9..=1.0 + 1e-9).contains(&t) {
                    continue;
                }
                let ty = y + ((1.0 - t) * bar_h as f64).round() as i32;
                root.draw(&PathElement::new(
                    vec![(bx + bw, ty), (bx + bw + 6, ty)],
                    BLACK.stroke_width(1),
                ))?;
                root.draw_text(
                    &fmt_num(v),
                    &font(14.0).pos(Pos::new(HPos::Left, VPos::Center)),
                    (bx + bw + 10, ty),
                )?;
            }
            if sc.log {
                root.draw_text(
                    "(log scale)",
                    &font(13.0).color(&RGBColor(80, 80, 80)),
                    (bx - 4, y + bar_h + 8),
                )?;
                y += 20;
            }
            y += bar_h + 30;
        } else {
            root.draw_text("no values above threshold", &font(14.0), (x0, y))?;
            y += 40;
        }

        // Legend.
        let entry = |y: i32, text: &str, draw_swatch: &dyn Fn(i32) -> Res| -> Res {
            draw_swatch(y)?;
            root.draw_text(
                text,
                &font(14.0).pos(Pos::new(HPos::Left, VPos::Center)),
                (x0 + 42, y),
            )?;
            Ok(())
        };
        let line_swatch = |c: RGBColor, wdt: u32| {
            move |y: i32| -> Res {
                root.draw(&PathElement::new(
                    vec![(x0 + 2, y), (x0 + 34, y)],
                    c.stroke_width(wdt),
                ))?;
                Ok(())
            }
        };
        let (sx0, sx1) = (x0 + 2, x0 + 34);
        for ov in overlays {
            let c = rgb(ov.color);
            y += 12;
            if !ov.polygons.is_empty() {
                entry(y, ov.label, &|y| {
                    root.draw(&Rectangle::new(
                        [(sx0 + 4, y - 7), (sx1 - 4, y + 7)],
                        c.stroke_width(2),
                    ))?;
                    Ok(())
                })?;
            } else if !ov.lines.is_empty() {
                entry(y, ov.label, &line_swatch(c, 2))?;
            } else {
                entry(y, ov.label, &|y| {
                    root.draw(&Circle::new(((sx0 + sx1) / 2, y), 5, c.filled()))?;
                    root.draw(&Circle::new(((sx0 + sx1) / 2, y), 5, BLACK.stroke_width(1)))?;
                    Ok(())
                })?;
            }
            y += 12;
        }
        for (k, &level) in contours.iter().enumerate() {
            y += 12;
            let c = rgb(CONTOUR_COLORS[k % CONTOUR_COLORS.len()]);
            entry(y, &level_text(layer.label, level), &|y| {
                if c == WHITE {
                    root.draw(&PathElement::new(
                        vec![(sx0, y), (sx1, y)],
                        BLACK.stroke_width(4),
                    ))?;
                }
                line_swatch(c, 2)(y)
            })?;
            y += 12;
        }
        y += 12;
        entry(
            y,
            &format!("elevation contours, {} m", fmt_num(step)),
            &line_swatch(RGBColor(110, 100, 90), 1),
        )?;
        y += 30;

        // Scale bar and north arrow, aligned with the bottom of the map where there is room.
        let m_per_px = (ext.2 - ext.0) / w as f64;
        let max_len = (pw_avail as f64 - 20.0) * m_per_px;
        let len = [
            5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0, 20000.0,
            50000.0,
        ]
        .into_iter()
        .rev()
        .find(|&l| l <= max_len)
        .unwrap_or(5.0);
        let bar_px = (len / m_per_px).round() as i32;
        let sy = (yr.end - 4).max(y + 120);
        let sx = x0 + 4;
        for k in 0..4 {
            let a = sx + bar_px * k / 4;
            let b = sx + bar_px * (k + 1) / 4;
            let fill = if k % 2 == 0 {
                BLACK.filled()
            } else {
                WHITE.filled()
            };
            root.draw(&Rectangle::new([(a, sy - 8), (b, sy)], fill))?;
        }
        root.draw(&Rectangle::new(
            [(sx, sy - 8), (sx + bar_px, sy)],
            BLACK.stroke_width(1),
        ))?;
        let lab = if len >= 1000.0 {
            format!("{} km", fmt_num(len / 1000.0))
        } else {
            format!("{} m", fmt_num(len))
        };
        let top = font(13.0).pos(Pos::new(HPos::Center, VPos::Bottom));
        root.draw_text("0", &top, (sx, sy - 11))?;
        root.draw_text(&lab, &top, (sx + bar_px, sy - 11))?;
        // North arrow above the scale bar.
        let (ax, ay) = (sx + 10, sy - 62);
        let tip = (ax, ay - 18);
        root.draw(&Poly::new(
            vec![tip, (ax - 9, ay + 16), (ax, ay + 9)],
            BLACK.filled(),
        ))?;
        root.draw(&Poly::new(
            vec![tip, (ax + 9, ay + 16), (ax, ay + 9)],
            WHITE.filled(),
        ))?;
        root.draw(&PathElement::new(
            vec![tip, (ax + 9, ay + 16), (ax, ay + 9), (ax - 9, ay + 16), tip],
            BLACK.stroke_width(1),
        ))?;
        root.draw_text(
            "N",
            &bold(16.0).pos(Pos::new(HPos::Center, VPos::Bottom)),
            (ax, tip.1 - 3),
        )?;
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------------
// Charts
// ---------------------------------------------------------------------------------------------

/// Finite range of `v` padded by 5 % (a unit range around a constant; [0, 1] when empty).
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

/// Draws `title` centred in a 48 px band at the top and returns the area below it.
fn title_band<'a>(root: &Area<'a>, title: &str) -> Res<Area<'a>> {
    let (w, _) = root.dim_in_pixel();
    let mut size = 22.0;
    while size > 12.0 && root.estimate_text_size(title, &bold(size))?.0 + 20 > w {
        size -= 1.0;
    }
    let style = bold(size).pos(Pos::new(HPos::Center, VPos::Center));
    root.draw_text(title, &style, (w as i32 / 2, 26))?;
    Ok(root.split_vertically(48).1)
}

/// Largest font size (≤ `max`) at which `text` fits in `avail` pixels.
fn fit_font(area: &Area, text: &str, max: f64, avail: u32) -> Res<f64> {
    let mut s = max;
    while s > 9.0 && area.estimate_text_size(text, &font(s))?.0 > avail {
        s -= 1.0;
    }
    Ok(s)
}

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
    const PANEL_H: u32 = 210;
    const XLAB: u32 = 55;
    let n = panels.len() as u32;
    let size = (1200, 50 + n * PANEL_H + XLAB + 10);
    let (t0, t1) = {
        let (lo, hi) = padded_range(t_s.iter().copied());
        let (dlo, dhi) = (
            t_s.iter()
                .copied()
                .filter(|v| v.is_finite())
                .reduce(f64::min),
            t_s.iter()
                .copied()
                .filter(|v| v.is_finite())
                .reduce(f64::max),
        );
        match (dlo, dhi) {
            (Some(a), Some(b)) if b > a => (a, b),
            _ => (lo, hi),
        }
    };
    write_atomic(path, size, |root| {
        let body = title_band(root, title)?;
        let (_, yr) = body.get_pixel_range();
        let mut rest = body.clone();
        let mut areas = Vec::new();
        let last_h = (yr.end - yr.start) as u32 - (n - 1) * PANEL_H;
        for k in 0..n {
            if k + 1 < n {
                let (a, b) = rest.split_vertically(PANEL_H);
                areas.push(a);
                rest = b;
            } else {
                areas.push(rest.clone());
            }
        }
        for (k, (s, area)) in panels.iter().zip(&areas).enumerate() {
            let last = k + 1 == panels.len();
            let ydesc = if s.unit.is_empty() {
                s.label.to_string()
            } else {
                format!("{} ({})", s.label, s.unit)
            };
            let plot_h = if last { last_h - XLAB } else { PANEL_H } - 16;
            let dsize = fit_font(area, &ydesc, 15.0, plot_h)?;
            let m = s.values.len().min(t_s.len());
            let (ylo, yhi) = padded_range(s.values[..m].iter().copied());
            let mut chart = ChartBuilder::on(area)
                .margin_top(8)
                .margin_bottom(8)
                .margin_left(10)
                .margin_right(30)
                .x_label_area_size(if last { XLAB } else { 0 })
                .y_label_area_size(100)
                .build_cartesian_2d(t0..t1, ylo..yhi)?;
            let mut mesh = chart.configure_mesh();
            mesh.x_labels(12)
                .y_labels(6)
                .x_label_formatter(&|v| fmt_num(*v))
                .y_label_formatter(&|v| fmt_num(*v))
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
        }
        Ok(())
    })
}

/// Marker `kind` (circle, square, triangle, diamond, inverted triangle, hexagon) as pixel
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

/// An x–y chart of several curves with distinct colours and markers and a legend; `log_x` and
/// `log_y` use log axes (non-positive values are dropped there).
pub fn xy_png(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    log_x: bool,
    log_y: bool,
    curves: &[Curve],
) -> Result<(), PlotError> {
    let tx = |v: f64| {
        if log_x {
            if v > 0.0 { v.log10() } else { f64::NAN }
        } else {
            v
        }
    };
    let ty = |v: f64| {
        if log_y {
            if v > 0.0 { v.log10() } else { f64::NAN }
        } else {
            v
        }
    };
    let (x0, x1) = axis_range(curves.iter().flat_map(|c| c.x.iter().copied()), log_x);
    let (y0, y1) = axis_range(curves.iter().flat_map(|c| c.y.iter().copied()), log_y);
    let data: Vec<Vec<(f64, f64)>> = curves
        .iter()
        .map(|c| {
            c.x.iter()
                .zip(c.y)
                .map(|(&x, &y)| (tx(x), ty(y)))
                .collect::<Vec<_>>()
        })
        .collect();
    let size = (1100, 760);
    write_atomic(path, size, |root| {
        let body = title_band(root, title)?;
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
        let mut chart = ChartBuilder::on(&body)
            .margin(12)
            .margin_right(30)
            .x_label_area_size(60)
            .y_label_area_size(100)
            .build_cartesian_2d(xs, ys)?;
        let fx = move |v: &f64| fmt_num(if log_x { 10f64.powf(*v) } else { *v });
        let fy = move |v: &f64| fmt_num(if log_y { 10f64.powf(*v) } else { *v });
        let ysize = fit_font(&body, y_label, 16.0, 600)?;
        chart
            .configure_mesh()
            .x_label_formatter(&fx)
            .y_label_formatter(&fy)
            .label_style(font(15.0))
            .axis_desc_style(font(ysize))
            .light_line_style(RGBColor(238, 238, 238))
            .bold_line_style(RGBColor(200, 200, 200))
            .x_desc(x_label)
            .y_desc(y_label)
            .draw()?;

        // Legend goes into the corner with the fewest data points.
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
        for (k, (c, pts)) in curves.iter().zip(&data).enumerate() {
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
                (k * every / curves.len().max(1)) % every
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
                .label(c.label)
                .legend(move |(x, y)| marker_el!((x, y), &shape, col, true));
        }
        if !curves.is_empty() {
            let pos = match corner {
                0 => SeriesLabelPosition::UpperRight,
                1 => SeriesLabelPosition::UpperLeft,
                2 => SeriesLabelPosition::LowerRight,
                _ => SeriesLabelPosition::LowerLeft,
            };
            chart
                .configure_series_labels()
                .position(pos)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::GridGeom;

    fn png_ok(p: &Path) {
        let bytes = std::fs::read(p).expect("PNG written");
        assert!(
            bytes.len() > 5_000,
            "{} is only {} bytes",
            p.display(),
            bytes.len()
        );
        assert_eq!(&bytes[1..4], b"PNG");
        let leftovers: Vec<_> = std::fs::read_dir(p.parent().unwrap())
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().contains(".tmp."))
            .collect();
        assert!(leftovers.is_empty(), "temporary files left behind");
    }

    /// Inclined plane (descending east) with a Gaussian bump of "pressure".
    fn synthetic() -> (Raster<f64>, Raster<f64>) {
        let g = GridGeom::new(160, 110, 1000.0, 5000.0, 5.0);
        let mut dem = Raster::filled(g.clone(), 0.0);
        let mut f = Raster::filled(g.clone(), 0.0);
        for j in 0..g.nrows {
            for i in 0..g.ncols {
                let (x, y) = g.center(i, j);
                let (u, v) = (x - 1000.0, y - 5000.0);
                dem.set(i, j, 1800.0 - 0.6 * u + 20.0 * (v / 80.0).sin());
                let r2 = ((u - 450.0) / 120.0).powi(2) + ((v - 300.0) / 70.0).powi(2);
                f.set(i, j, 300.0 * (-r2).exp());
            }
        }
        // NODATA corner.
        for j in 0..20 {
            for i in 0..30 {
                dem.set(i, j, f64::NAN);
            }
        }
        (dem, f)
    }

    #[test]
    fn map_renders_with_overlays_and_contours() {
        let dir = tempfile::tempdir().unwrap();
        let (dem, f) = synthetic();
        let rel = Polygon {
            rings: vec![vec![
                (1100.0, 5200.0),
                (1200.0, 5200.0),
                (1200.0, 5350.0),
                (1100.0, 5350.0),
            ]],
        };
        let line = Polyline {
            points: vec![(1050.0, 5300.0), (1500.0, 5300.0), (1900.0, 5320.0)],
        };
        let polys = [rel];
        let lines = [line];
        let overlays = [
            Overlay {
                polygons: &polys,
                lines: &[],
                points: &[],
                color: (0, 120, 255),
                label: "release area",
            },
            Overlay {
                polygons: &[],
                lines: &lines,
                points: &[(1600.0, 5300.0)],
                color: (20, 160, 40),
                label: "thalweg",
            },
        ];
        for log in [false, true] {
            let p = dir.path().join(format!("sub/map_{log}.png"));
            let layer = MapLayer {
                field: &f,
                label: "peak pressure (kPa)",
                log_scale: log,
                min_visible: 1.0,
            };
            let t = std::time::Instant::now();
            map_png(
                &p,
                "Synthetic slope: peak pressure",
                &dem,
                &layer,
                &overlays,
                &[3.0, 30.0, 100.0],
            )
            .unwrap();
            eprintln!("map rendered in {:?}", t.elapsed());
            png_ok(&p);
        }
    }

    #[test]
    fn map_survives_nan_and_zero_fields() {
        let dir = tempfile::tempdir().unwrap();
        let (dem, f) = synthetic();
        let zero = Raster::filled(f.geom.clone(), 0.0);
        let nan = Raster::filled(f.geom.clone(), f64::NAN);
        let all_nan_dem = Raster::filled(dem.geom.clone(), f64::NAN);
        for (k, (d, field)) in [
            (&dem, &zero),
            (&dem, &nan),
            (&all_nan_dem, &f),
            (&all_nan_dem, &nan),
        ]
        .into_iter()
        .enumerate()
        {
            for log in [false, true] {
                let p = dir.path().join(format!("m{k}_{log}.png"));
                let layer = MapLayer {
                    field,
                    label: "flow thickness (m)",
                    log_scale: log,
                    min_visible: 0.0,
                };
                map_png(&p, "degenerate", d, &layer, &[], &[1.0]).unwrap();
                png_ok(&p);
            }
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
        xy_png(&p, "Curves", "x (-)", "y (-)", false, false, &curves).unwrap();
        png_ok(&p);
        let p = dir.path().join("xy_log.png");
        xy_png(&p, "Curves, log–log", "x (-)", "y (-)", true, true, &curves).unwrap();
        png_ok(&p);
        let p = dir.path().join("xy_empty.png");
        xy_png(&p, "Nothing", "x", "y", true, false, &[]).unwrap();
        assert!(p.exists());
        assert!(matches!(
            timeseries_png(&dir.path().join("none.png"), "x", &t, &[]),
            Err(PlotError::Data { .. })
        ));
    }

    #[test]
    fn ticks_and_labels() {
        let t: Vec<String> = linear_ticks(0.0, 1.0, 5).into_iter().map(fmt_num).collect();
        assert_eq!(t, ["0", "0.2", "0.4", "0.6", "0.8", "1"]);
        let (major, _) = log_ticks(1.0, 1000.0);
        assert_eq!(major, vec![1.0, 10.0, 100.0, 1000.0]);
        assert_eq!(fmt_num(0.30000000000000004), "0.3");
        assert_eq!(fmt_num(1500.0), "1500");
        assert_eq!(fmt_num(2.5e7), "2.5e7");
        assert_eq!(level_text("peak pressure (kPa)", 30.0), "30 kPa");
        assert_eq!(level_text("depth", 1.5), "depth = 1.5");
    }

    #[test]
    fn marching_squares_finds_a_circle() {
        let g = GridGeom::new(50, 50, 0.0, 0.0, 1.0);
        let mut r = Raster::filled(g.clone(), 0.0);
        for j in 0..50 {
            for i in 0..50 {
                let (x, y) = g.center(i, j);
                r.set(i, j, ((x - 25.0).powi(2) + (y - 25.0).powi(2)).sqrt());
            }
        }
        let segs = iso_segments(&r, 10.0);
        let len: f64 = segs
            .iter()
            .map(|[a, b]| ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt())
            .sum();
        assert!(
            (len - 2.0 * std::f64::consts::PI * 10.0).abs() < 1.0,
            "length {len}"
        );
    }
}
