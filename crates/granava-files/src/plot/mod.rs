//! PNG figures, by kind: hazard maps over a hillshade ([`map`]), stacked time series and
//! generic x–y charts ([`charts`]), the ROC curve of a probability map ([`roc`]). This file holds what they share: the embedded fonts,
//! colours and the colour map, ticks and number labels, the title band, [`PlotError`] and the
//! atomic PNG writer.
//!
//! Text is rendered with the embedded DejaVu Sans font (no system fonts needed). Every file is
//! written atomically: drawn to a temporary name in the target directory, then renamed.

use std::error::Error;
use std::path::{Path, PathBuf};
use std::sync::Once;

use crate::io::{self, IoError};
use granava_core::terrain::Raster;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};

pub mod charts;
pub mod corner;
pub mod map;
pub mod roc;
pub mod sbc;

pub use charts::{Curve, Series, XySpec, timeseries_png, xy_png};
pub use corner::{CornerParam, corner_png};
pub use map::{MapLayer, MapSpec, Overlay, contours_qml, map_png, outline_qml};
pub use roc::{RocSpec, roc_png};
pub use sbc::{SbcCoverage, SbcRanks, sbc_png};

/// Failure to produce a figure; every variant names the output path.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Writing the file (the error names it).
    #[error(transparent)]
    Write(#[from] IoError),
    #[error("{path}: drawing failed: {msg}")]
    Draw { path: PathBuf, msg: String },
    #[error("{path}: nothing to plot: {msg}")]
    Data { path: PathBuf, msg: String },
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

/// Encodes an RGB8 image as PNG into `w`: the fast deflate (the one plotters' own writer uses)
/// with the Paeth filter on every row. Against plotters' adaptive choice among all five filters
/// per row, encoding a run's two pictures takes 40 % fewer instructions, for the same size of
/// `map.png` and a line chart some 20 % larger.
fn encode_png(
    w: &mut dyn std::io::Write,
    rgb: &[u8],
    (width, height): (u32, u32),
) -> std::io::Result<()> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    PngEncoder::new_with_quality(w, CompressionType::Fast, FilterType::Paeth)
        .write_image(rgb, width, height, image::ColorType::Rgb8)
        .map_err(std::io::Error::other)
}

/// Draws into memory, then writes the PNG atomically (`io::write_with_atomic`): nothing is
/// written when drawing fails, and never a half-written file under `path`.
pub(crate) fn write_atomic(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Area) -> Res,
) -> Result<(), PlotError> {
    ensure_fonts();
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    (|| -> Res {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
        Ok(())
    })()
    .map_err(|e| PlotError::Draw {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    io::write_with_atomic(path, |w| encode_png(w, &rgb, size))?;
    Ok(())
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

/// The QGIS style (`.qml`) of a single-band raster, coloured like its PNG map: the colour map
/// over `range` (or 0 to the largest finite value, 1 if there is none), the legend's values
/// written with `unit` (a fraction: plain 0–1), and with `transparent_zero` the cells at the
/// bottom of the range left undrawn (no snow, p = 0), as on the maps.
pub fn raster_qml(
    r: &Raster<f64>,
    unit: &str,
    range: Option<(f64, f64)>,
    transparent_zero: bool,
) -> String {
    let (lo, hi) = range.unwrap_or_else(|| {
        let max = r
            .data
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max);
        (0.0, if max > 0.0 { max } else { 1.0 })
    });
    let label = |v: f64| {
        if unit == "1" {
            granava_core::numfmt::tick(v)
        } else {
            format!("{} {unit}", granava_core::numfmt::tick(v))
        }
    };
    crate::io::qml::raster_ramp(&crate::io::qml::Ramp {
        lo,
        hi,
        colours: &CMAP,
        transparent_lo: transparent_zero,
        label: &label,
    })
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

#[cfg(test)]
/// Asserts that `p` is a PNG of some substance and that no temporary file was left beside it.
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
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left behind");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_and_labels() {
        let t: Vec<String> = linear_ticks(0.0, 1.0, 5)
            .into_iter()
            .map(granava_core::numfmt::tick)
            .collect();
        assert_eq!(t, ["0", "0.2", "0.4", "0.6", "0.8", "1"]);
        let (major, _) = log_ticks(1.0, 1000.0);
        assert_eq!(major, vec![1.0, 10.0, 100.0, 1000.0]);
    }

    /// What is drawn is what the PNG holds, pixel for pixel: size, channel order, rows (a
    /// filled rectangle covers the half-open box of its corners).
    #[test]
    fn the_png_holds_the_drawn_pixels() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("square.png");
        let (w, h) = (120u32, 80u32);
        write_atomic(&p, (w, h), |root| {
            root.draw(&Rectangle::new(
                [(10, 20), (29, 49)],
                RGBColor(200, 30, 90).filled(),
            ))?;
            Ok(())
        })
        .unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (w, h));
        for (x, y, px) in img.enumerate_pixels() {
            let inside = (10..29).contains(&x) && (20..49).contains(&y);
            let want = if inside {
                [200, 30, 90]
            } else {
                [255, 255, 255]
            };
            assert_eq!(px.0, want, "pixel ({x}, {y})");
        }
    }
}
