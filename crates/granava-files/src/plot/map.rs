//! The map figure: a field in colour over a grey hillshade with elevation contours, iso-lines
//! of the field, vector overlays, and a side panel with the colour bar, the legend, a scale bar
//! and a north arrow.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::element::Polygon as Poly;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{
    Area, PlotError, Res, bold, cmap, font, linear_ticks, log_ticks, rgb, title_band, write_atomic,
};
use granava_core::numfmt::tick;
use granava_core::terrain::{Polygon, Polyline, Raster, hillshade};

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

/// Everything one map shows (the output path aside).
pub struct MapSpec<'a> {
    pub title: &'a str,
    /// Elevation: the hillshade, the elevation contours and the extent (its finite cells).
    pub dem: &'a Raster<f64>,
    /// The field in colour.
    pub layer: MapLayer<'a>,
    /// Outlines, lines and points, one legend entry each.
    pub overlays: &'a [Overlay<'a>],
    /// Levels of the field drawn as iso-lines, one legend entry each.
    pub contours: &'a [f64],
    /// Colour scale fixed to (lo, hi), e.g. (0, 100) for probabilities in percent; `None`: the
    /// range of the visible values.
    pub range: Option<(f64, f64)>,
}

/// Colours for iso-lines of the field, chosen to stand out against [`CMAP`](super::CMAP) and grey.
const CONTOUR_COLORS: [(u8, u8, u8); 5] = [
    (0, 0, 0),
    (0, 90, 255),
    (0, 170, 160),
    (30, 150, 30),
    (255, 255, 255),
];

/// The QGIS style of polygons whose `property` holds one of `levels` (the zones of a
/// probability map): outlines only, in the colours the PNG map draws those levels' iso-lines
/// in, one legend entry each (`label` writes it).
pub fn contours_qml(property: &str, levels: &[f64], label: &dyn Fn(f64) -> String) -> String {
    let classes: Vec<crate::io::qml::OutlineClass> = levels
        .iter()
        .enumerate()
        .map(|(k, &v)| {
            let (r, g, b) = CONTOUR_COLORS[k % CONTOUR_COLORS.len()];
            crate::io::qml::OutlineClass {
                value: v,
                label: label(v),
                colour: [r, g, b],
            }
        })
        .collect();
    crate::io::qml::outlines(Some(property), &classes)
}

/// The QGIS style of an outline (an affected area): black lines, no fill, as the maps draw it.
pub fn outline_qml() -> String {
    crate::io::qml::outlines(
        None,
        &[crate::io::qml::OutlineClass {
            value: 0.0,
            label: String::new(),
            colour: [0, 0, 0],
        }],
    )
}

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
    let mut out = Vec::new();
    if !level.is_finite() {
        return out;
    }
    for_squares(r, |v, corner| square_segments(&v, &corner, level, &mut out));
    out
}

/// Iso-line segments of `r` at the levels `k · step` for k in `ks`, one list per level: the
/// same segments as `iso_segments` level by level, in one pass over the grid (each square
/// visits only the levels between its corners), which is what makes elevation contours cheap.
fn iso_segments_levels(
    r: &Raster<f64>,
    step: f64,
    ks: std::ops::RangeInclusive<i64>,
) -> Vec<Vec<Seg>> {
    let (k0, k1) = (*ks.start(), *ks.end());
    let mut out: Vec<Vec<Seg>> = (k0..=k1).map(|_| Vec::new()).collect();
    if !(step > 0.0) || k0 > k1 {
        return out;
    }
    for_squares(r, |v, corner| {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        // Levels with lo < level ≤ hi cross the square (`square_segments` skips the others).
        let mut k = ((lo / step).floor() as i64).max(k0);
        while k <= k1 && (k as f64) * step <= hi {
            let level = k as f64 * step;
            if level > lo {
                square_segments(&v, &corner, level, &mut out[(k - k0) as usize]);
            }
            k += 1;
        }
    });
    out
}

/// Calls `f(values, corners)` for every square of four finite cell centres, row by row.
fn for_squares(r: &Raster<f64>, mut f: impl FnMut([f64; 4], [(f64, f64); 4])) {
    let g = &r.geom;
    if g.ncols < 2 || g.nrows < 2 {
        return;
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
            let (x0, y0) = g.center(i, j);
            let c = g.cell;
            f(v, [(x0, y0), (x0 + c, y0), (x0 + c, y0 + c), (x0, y0 + c)]);
        }
    }
}

/// The marching-squares segments of one square at `level`.
fn square_segments(v: &[f64; 4], corner: &[(f64, f64); 4], level: f64, out: &mut Vec<Seg>) {
    let above = v.map(|x| x >= level);
    if above.iter().all(|&a| a) || above.iter().all(|&a| !a) {
        return;
    }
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
    let mut edges = [0usize; 4];
    let mut n = 0;
    for e in 0..4 {
        if above[ends[e].0] != above[ends[e].1] {
            edges[n] = e;
            n += 1;
        }
    }
    if n == 2 {
        out.push([cross(edges[0]), cross(edges[1])]);
    } else if n == 4 {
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
            format!("{} {unit}", tick(level))
        }
        _ => format!("{label} = {}", tick(level)),
    }
}

// ---------------------------------------------------------------------------------------------
// The figure
// ---------------------------------------------------------------------------------------------

/// Map extent (x_min, y_min, x_max, y_max) in metres.
type Extent = (f64, f64, f64, f64);

type MapChart<'c, 'b> =
    ChartContext<'c, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

// Layout (pixels).
const TITLE_H: u32 = 50;
const PANEL_W: u32 = 280;
const YLAB: u32 = 92;
const XLAB: u32 = 58;
const M: u32 = 12;
/// Opacity of the field over the hillshade.
const ALPHA: f64 = 0.80;

/// Writes the map `spec` to `path`: the field over a grey hillshade of the DEM (north up,
/// cropped to the finite DEM), with elevation contours, iso-lines of the field at
/// `spec.contours`, the overlays, a colour bar, a legend, a scale bar and a north arrow.
pub fn map_png(path: &Path, spec: &MapSpec) -> Result<(), PlotError> {
    check_rasters(path, spec)?;
    let ext = finite_extent(spec.dem);
    let lay = Layout::new(ext, spec.overlays.len() + spec.contours.len());
    let scale = field_scale(&spec.layer).map(|sc| match spec.range {
        Some((lo, hi)) if hi > lo => Scale {
            lo,
            hi,
            log: sc.log,
        },
        _ => sc,
    });
    let title = if scale.is_none() {
        format!("{} (no values above threshold)", spec.title)
    } else {
        spec.title.to_string()
    };

    write_atomic(path, lay.size, |root| {
        title_band(root, &title)?;
        let (_, body) = root.split_vertically(TITLE_H);
        let (map_area, panel) = body.split_horizontally(lay.left_w);
        let (map_area, _) = map_area.split_vertically(lay.map_h);
        let mut chart = map_axes(&map_area, ext)?;
        let (xr, yr) = chart.plotting_area().get_pixel_range();
        let (w, h) = (
            (xr.end - xr.start).max(1) as usize,
            (yr.end - yr.start).max(1) as usize,
        );
        let mut buf = shaded_field(spec, scale.as_ref(), ext, (w, h));
        let step = elevation_contours(&mut buf, spec.dem, ext, (w, h));
        let img = BitMapElement::with_owned_buffer((ext.0, ext.3), (w as u32, h as u32), buf)
            .ok_or("image buffer size mismatch")?;
        chart.draw_series(std::iter::once(img))?;
        field_contours(&mut chart, spec, ext)?;
        overlays(&mut chart, spec.overlays, ext)?;

        let (pxr, _) = panel.get_pixel_range();
        let side = Side {
            root,
            x0: pxr.start + 10,
            avail: (pxr.end - pxr.start - 22).max(50) as u32,
        };
        let y = side.colour_bar(spec.layer.label, scale.as_ref(), lay.bar_h)?;
        let y = side.legend(y, spec, step)?;
        let m_per_px = (ext.2 - ext.0) / w as f64;
        side.scale_bar_and_north(m_per_px, (yr.end - 4).max(y + 120))
    })
}

fn check_rasters(path: &Path, spec: &MapSpec) -> Result<(), PlotError> {
    let (dem, field) = (spec.dem, spec.layer.field);
    let g = &dem.geom;
    if g.is_empty() || dem.data.len() != g.len() || g.cell.is_nan() || g.cell <= 0.0 {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            msg: "empty or malformed DEM".into(),
        });
    }
    if field.data.len() != field.geom.len() {
        return Err(PlotError::Data {
            path: path.to_path_buf(),
            msg: "malformed field raster".into(),
        });
    }
    Ok(())
}

/// Bounding box of the finite DEM cells (the whole grid when there is none).
fn finite_extent(dem: &Raster<f64>) -> Extent {
    let g = &dem.geom;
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
    (
        g.x_min + i0 as f64 * g.cell,
        g.y_min + j0 as f64 * g.cell,
        g.x_min + (i1 + 1) as f64 * g.cell,
        g.y_min + (j1 + 1) as f64 * g.cell,
    )
}

/// Pixel sizes of the figure's parts.
struct Layout {
    /// Width of the map with its axis labels and margins.
    left_w: u32,
    /// Height of the map with its axis labels and top margin.
    map_h: u32,
    /// Height of the colour bar.
    bar_h: u32,
    /// The whole image.
    size: (u32, u32),
}

impl Layout {
    /// The map at most 900 px wide and 1000 px high at the extent's aspect; the side panel
    /// tall enough for `legend_entries` besides the fixed ones.
    fn new(ext: Extent, legend_entries: usize) -> Layout {
        let aspect = (ext.3 - ext.1) / (ext.2 - ext.0);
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
        let panel_h = M + 30 + bar_h + 50 + 24 * legend_entries as u32 + 42 + 135;
        Layout {
            left_w,
            map_h,
            bar_h,
            size: (left_w + PANEL_W, TITLE_H + (map_h + 10).max(panel_h)),
        }
    }
}

/// The map's axes in metres, with their labels.
fn map_axes<'c, 'b>(area: &'c Area<'b>, ext: Extent) -> Res<MapChart<'c, 'b>> {
    let mut chart = ChartBuilder::on(area)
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
    Ok(chart)
}

/// The `w` × `h` RGB image of the plotting area: the hillshade (white where the DEM is NaN)
/// with the visible field blended on top.
fn shaded_field(
    spec: &MapSpec,
    scale: Option<&Scale>,
    ext: Extent,
    (w, h): (usize, usize),
) -> Vec<u8> {
    let (dem, layer) = (spec.dem, &spec.layer);
    let g = &dem.geom;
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
    let fcol: Vec<Option<[u8; 3]>> = match scale {
        Some(sc) => layer
            .field
            .data
            .iter()
            .map(|&v| is_visible(v, layer).then(|| cmap(sc.norm(v))))
            .collect(),
        None => vec![None; fg.len()],
    };
    // Grid column (row) of each pixel column (row), per grid.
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
    let cells = |px: &[f64], n: usize, x0: f64, c: f64| -> Vec<Option<usize>> {
        px.iter().map(|&x| idx(x, n, x0, c)).collect()
    };
    let dcol = cells(&px_x, g.ncols, g.x_min, g.cell);
    let drow = cells(&px_y, g.nrows, g.y_min, g.cell);
    let fcolx = cells(&px_x, fg.ncols, fg.x_min, fg.cell);
    let frow = cells(&px_y, fg.nrows, fg.y_min, fg.cell);
    let mut buf = vec![255u8; w * h * 3];
    for (py, row) in buf.chunks_exact_mut(w * 3).enumerate() {
        let (dj, fj) = (drow[py], frow[py]);
        for (px, o) in row.chunks_exact_mut(3).enumerate() {
            let grey = match (dcol[px], dj) {
                (Some(i), Some(j)) => grey[g.idx(i, j)],
                _ => 255,
            };
            let fc = match (fcolx[px], fj) {
                (Some(i), Some(j)) => fcol[fg.idx(i, j)],
                _ => None,
            };
            match fc {
                // The field blended over the shade, rounded to the nearest level.
                Some(fc) => {
                    let base = grey as f64;
                    for k in 0..3 {
                        o[k] = (ALPHA * fc[k] as f64 + (1.0 - ALPHA) * base).round() as u8;
                    }
                }
                // The shade alone is already a whole level: no rounding (a libm call per
                // channel on the baseline x86-64 target) for most of the picture.
                None => o.fill(grey),
            }
        }
    }
    buf
}

/// Elevation contours, anti-aliased into the image `buf`; every fifth one darker. Returns the
/// contour interval (m).
fn elevation_contours(
    buf: &mut [u8],
    dem: &Raster<f64>,
    ext: Extent,
    (w, h): (usize, usize),
) -> f64 {
    let (zmin, zmax) = (dem.min_finite(), dem.max_finite());
    let step = contour_step(zmax.unwrap_or(0.0) - zmin.unwrap_or(0.0));
    if let (Some(zmin), Some(zmax)) = (zmin, zmax) {
        let to_px = |(x, y): (f64, f64)| {
            (
                (x - ext.0) / (ext.2 - ext.0) * w as f64 - 0.5,
                (ext.3 - y) / (ext.3 - ext.1) * h as f64 - 0.5,
            )
        };
        let k0 = (zmin / step).ceil() as i64;
        let mut k1 = k0 - 1;
        while (k1 + 1) as f64 * step <= zmax {
            k1 += 1;
        }
        for (k, segs) in (k0..=k1).zip(iso_segments_levels(dem, step, k0..=k1)) {
            let alpha = if k % 5 == 0 { 0.75 } else { 0.4 };
            for [a, b] in segs {
                aa_line(buf, (w, h), to_px(a), to_px(b), [50, 40, 30], alpha);
            }
        }
    }
    step
}

/// Iso-lines of the field at `spec.contours`, one colour each.
fn field_contours(chart: &mut MapChart, spec: &MapSpec, ext: Extent) -> Res {
    for (k, &level) in spec.contours.iter().enumerate() {
        let style =
            ShapeStyle::from(&rgb(CONTOUR_COLORS[k % CONTOUR_COLORS.len()])).stroke_width(2);
        let segs = iso_segments(spec.layer.field, level);
        chart.draw_series(
            segs.into_iter()
                .filter_map(|s| clip(s, ext))
                .map(|s| PathElement::new(s.to_vec(), style)),
        )?;
    }
    Ok(())
}

/// Polygon outlines and lines clipped to the map, and the points inside it.
fn overlays(chart: &mut MapChart, overlays: &[Overlay], ext: Extent) -> Res {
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
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The side panel
// ---------------------------------------------------------------------------------------------

/// The side panel, drawn in the whole image's pixel coordinates.
struct Side<'r, 'b> {
    root: &'r Area<'b>,
    /// Left edge of the panel's content.
    x0: i32,
    /// Width available to the content.
    avail: u32,
}

impl Side<'_, '_> {
    /// The field's label and its colour bar (or a note that nothing is visible) from the top of
    /// the panel; returns the y below them.
    fn colour_bar(&self, label: &str, scale: Option<&Scale>, bar_h: u32) -> Res<i32> {
        let (root, x0) = (self.root, self.x0);
        let mut y = TITLE_H as i32 + M as i32;
        let mut lsize = 16.0;
        while lsize > 10.0 && root.estimate_text_size(label, &bold(lsize))?.0 > self.avail {
            lsize -= 1.0;
        }
        root.draw_text(label, &bold(lsize), (x0, y))?;
        y += 30;
        let Some(sc) = scale else {
            root.draw_text("no values above threshold", &font(14.0), (x0, y))?;
            return Ok(y + 40);
        };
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
                &tick(v),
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
        Ok(y + bar_h + 30)
    }

    /// One legend entry per overlay and per field contour, then the elevation contours (at
    /// `step` m), from `y` down; returns the y below them.
    fn legend(&self, mut y: i32, spec: &MapSpec, step: f64) -> Res<i32> {
        let (root, x0) = (self.root, self.x0);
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
        for ov in spec.overlays {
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
        for (k, &level) in spec.contours.iter().enumerate() {
            y += 12;
            let c = rgb(CONTOUR_COLORS[k % CONTOUR_COLORS.len()]);
            entry(y, &level_text(spec.layer.label, level), &|y| {
                // A white line needs a dark edge to show on the white panel.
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
            &format!("elevation contours, {} m", tick(step)),
            &line_swatch(RGBColor(110, 100, 90), 1),
        )?;
        Ok(y + 30)
    }

    /// A scale bar with its bottom at `sy` (aligned with the bottom of the map where there is
    /// room) at `m_per_px` metres per map pixel, and a north arrow above it.
    fn scale_bar_and_north(&self, m_per_px: f64, sy: i32) -> Res {
        let root = self.root;
        let max_len = (self.avail as f64 - 20.0) * m_per_px;
        let len = [
            5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0, 20000.0,
            50000.0,
        ]
        .into_iter()
        .rev()
        .find(|&l| l <= max_len)
        .unwrap_or(5.0);
        let bar_px = (len / m_per_px).round() as i32;
        let sx = self.x0 + 4;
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
            format!("{} km", tick(len / 1000.0))
        } else {
            format!("{} m", tick(len))
        };
        let top = font(13.0).pos(Pos::new(HPos::Center, VPos::Bottom));
        root.draw_text("0", &top, (sx, sy - 11))?;
        root.draw_text(&lab, &top, (sx + bar_px, sy - 11))?;
        north_arrow(root, (sx + 10, sy - 62))
    }
}

/// A half-black, half-white arrow with an "N" above, centred on `(ax, ay)`.
fn north_arrow(root: &Area, (ax, ay): (i32, i32)) -> Res {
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::png_ok;
    use granava_core::terrain::GridGeom;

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
            let spec = MapSpec {
                title: "Synthetic slope: peak pressure",
                dem: &dem,
                layer: MapLayer {
                    field: &f,
                    label: "peak pressure (kPa)",
                    log_scale: log,
                    min_visible: 1.0,
                },
                overlays: &overlays,
                contours: &[3.0, 30.0, 100.0],
                range: None,
            };
            let t = std::time::Instant::now();
            map_png(&p, &spec).unwrap();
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
                let spec = MapSpec {
                    title: "degenerate",
                    dem: d,
                    layer: MapLayer {
                        field,
                        label: "flow thickness (m)",
                        log_scale: log,
                        min_visible: 0.0,
                    },
                    overlays: &[],
                    contours: &[1.0],
                    range: None,
                };
                map_png(&p, &spec).unwrap();
                png_ok(&p);
            }
        }
    }

    #[test]
    fn contour_labels() {
        assert_eq!(level_text("peak pressure (kPa)", 30.0), "30 kPa");
        assert_eq!(level_text("depth", 1.5), "depth = 1.5");
    }

    /// One pass over all levels gives, level by level, the segments of one pass per level:
    /// on a rough surface with NaN holes and corners exactly on levels.
    #[test]
    fn all_levels_in_one_pass_match_one_level_at_a_time() {
        let g = GridGeom::new(37, 23, 0.0, 0.0, 2.0);
        let mut r = Raster::filled(g.clone(), 0.0);
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        for j in 0..23 {
            for i in 0..37 {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                let z = (seed >> 11) as f64 / (1u64 << 53) as f64 * 100.0 + i as f64 * 3.0;
                // Every 11th cell NODATA, every 5th exactly on a 10 m level.
                let z = match (i + 37 * j) % 11 {
                    0 => f64::NAN,
                    5 => (z / 10.0).round() * 10.0,
                    _ => z,
                };
                r.set(i, j, z);
            }
        }
        let step = 10.0;
        let all = iso_segments_levels(&r, step, -1..=22);
        assert_eq!(all.len(), 24);
        let mut total = 0;
        for (k, segs) in (-1..=22).zip(&all) {
            assert_eq!(segs, &iso_segments(&r, k as f64 * step), "level {k}");
            total += segs.len();
        }
        assert!(total > 500, "the surface has contours to compare ({total})");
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
