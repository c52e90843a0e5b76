//! File formats: DEMs and result rasters (ESRI ASCII grid, GeoTIFF), polygon and line layers
//! (shapefile, GeoJSON), CRS comparison, atomic writes, and reading TOML input files.
//!
//! Every failure of a file format is an [`IoError`] that names the file, says what is wrong
//! where (line, field, cell) and how to fix it, because these messages are what a user sees when
//! a run is refused. [`FileError`] adds the two cases of an input file a user wrote (a bad value,
//! bad TOML) and is what the modules reading such files embed in their errors.
//! Rasters in memory are south-up (see [`granava_core::terrain`]); the readers and writers flip rows.

pub mod ascii;
pub mod budget;
pub mod crs;
pub mod file;
pub mod geotiff;
pub mod interrupt;
pub mod outdir;
pub mod qml;
pub mod vector;

pub use budget::BudgetError;
pub use crs::{crs_equivalent, epsg_of};
pub use file::{FileError, parse_toml, read_toml, read_toml_text};
pub use outdir::{FileEntry, Prepared, input_digest};
pub use vector::{
    LineLayer, VectorLayer, read_lines, read_lines_z, read_polygon_labels, read_polygons,
    write_features_geojson, write_polygons_geojson,
};

use granava_core::terrain::Raster;
use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// NODATA marker written to files (NaN in memory).
pub const NODATA_OUT: f64 = -9999.0;

/// Raster file format for outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RasterFormat {
    #[serde(rename = "geotiff", alias = "geo_tiff", alias = "tif")]
    GeoTiff,
    #[serde(alias = "asc")]
    Ascii,
}

impl RasterFormat {
    /// File extension without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            RasterFormat::GeoTiff => "tif",
            RasterFormat::Ascii => "asc",
        }
    }
}

/// Error of reading or writing a file. Each message names the file, the place in it and a fix.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    #[error("{}: file not found; check the path (relative paths start from the working directory)", .path.display())]
    NotFound { path: PathBuf },
    #[error("{}: cannot {action}: {source}", .path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: unsupported file extension `{ext}`; {expected}", .path.display())]
    UnsupportedExtension {
        path: PathBuf,
        ext: String,
        expected: &'static str,
    },
    #[error("{}: line {line}: bad ESRI ASCII grid header: {msg}", .path.display())]
    AsciiHeader {
        path: PathBuf,
        line: usize,
        msg: String,
    },
    #[error("{}: bad ESRI ASCII grid data: {msg}", .path.display())]
    AsciiData { path: PathBuf, msg: String },
    #[error(
        "{}: every cell is NODATA, so there is no terrain; check the NODATA value and the export of the DEM",
        .path.display()
    )]
    AllNoData { path: PathBuf },
    #[error("{}: GeoTIFF: {msg}", .path.display())]
    Tiff { path: PathBuf, msg: String },
    #[error("{}: shapefile: {msg}", .path.display())]
    Shapefile { path: PathBuf, msg: String },
    #[error(
        "{}: line {line}, column {column}: not valid JSON: {msg}; fix the syntax there (a JSON validator shows it)",
        .path.display()
    )]
    Json {
        path: PathBuf,
        line: usize,
        column: usize,
        msg: String,
    },
    #[error("{}: {msg}", .path.display())]
    Geometry { path: PathBuf, msg: String },
    #[error(
        "{}: feature {feature} (counting from 0) has no attribute `{attribute}`; available fields: {available}; add the field or name one of these",
        .path.display()
    )]
    MissingAttribute {
        path: PathBuf,
        feature: usize,
        attribute: String,
        available: String,
    },
    #[error("{}: cannot write raster: {msg}", .path.display())]
    BadRaster { path: PathBuf, msg: String },
    /// An output folder that cannot be taken over (see [`outdir::prepare`]).
    #[error("output folder {}: {msg}", .path.display())]
    OutDir { path: PathBuf, msg: String },
    /// The file ends before what its own header promises.
    #[error("{}: truncated file: {msg}; was it copied or exported completely? Copy or export it again", .path.display())]
    Truncated { path: PathBuf, msg: String },
    /// A value outside what can be physical, at a place in the file.
    #[error("{}: {msg}", .path.display())]
    NotPhysical { path: PathBuf, msg: String },
    /// A CRS that cannot be read, or one the solver cannot compute in (not metres).
    #[error("{}: {msg}", .path.display())]
    Crs { path: PathBuf, msg: String },
    /// The file asks for more memory than the budget ([`budget`]).
    #[error("{}: {source}", .path.display())]
    TooLarge {
        path: PathBuf,
        /// Boxed: the estimate's texts would make every `IoError` large.
        #[source]
        source: Box<BudgetError>,
    },
}

impl IoError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            IoError::NotFound { path }
            | IoError::Io { path, .. }
            | IoError::UnsupportedExtension { path, .. }
            | IoError::AsciiHeader { path, .. }
            | IoError::AsciiData { path, .. }
            | IoError::AllNoData { path }
            | IoError::Tiff { path, .. }
            | IoError::Shapefile { path, .. }
            | IoError::Json { path, .. }
            | IoError::Geometry { path, .. }
            | IoError::MissingAttribute { path, .. }
            | IoError::BadRaster { path, .. }
            | IoError::OutDir { path, .. }
            | IoError::Truncated { path, .. }
            | IoError::NotPhysical { path, .. }
            | IoError::Crs { path, .. }
            | IoError::TooLarge { path, .. } => path,
        }
    }

    /// Maps an OS error, turning "not found" into [`IoError::NotFound`].
    pub fn from_io(path: &Path, action: &'static str, e: std::io::Error) -> Self {
        if e.kind() == std::io::ErrorKind::NotFound {
            IoError::NotFound {
                path: path.to_path_buf(),
            }
        } else {
            IoError::Io {
                path: path.to_path_buf(),
                action,
                source: e,
            }
        }
    }
}

/// Lower-case extension of a path ("" if none).
pub(crate) fn ext_lower(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

/// Reads a whole text file, mapping errors to [`IoError`].
pub fn read_text(path: &Path) -> Result<String, IoError> {
    let bytes = fs::read(path).map_err(|e| IoError::from_io(path, "read the file", e))?;
    String::from_utf8(bytes).map_err(|e| IoError::Io {
        path: path.to_path_buf(),
        action: "read the file as text",
        source: std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "invalid UTF-8 at byte {}; save it as UTF-8 (or plain ASCII) text",
                e.utf8_error().valid_up_to()
            ),
        ),
    })
}

/// Reads an optional sidecar text file (e.g. `.prj`): `None` if absent or blank.
pub(crate) fn read_sidecar(path: &Path) -> Result<Option<String>, IoError> {
    if !path.is_file() {
        return Ok(None);
    }
    let s = read_text(path)?;
    let s = s.trim();
    Ok((!s.is_empty()).then(|| s.to_string()))
}

/// Reads an optional `.prj` (or other CRS text) sidecar: `None` if absent or blank; text that is
/// neither WKT nor `EPSG:nnnn` is refused, naming the file (it would otherwise be copied into
/// every output as the CRS); `EPSG:nnnn` is turned into WKT.
pub(crate) fn read_prj(path: &Path) -> Result<Option<String>, IoError> {
    let Some(text) = read_sidecar(path)? else {
        return Ok(None);
    };
    check_crs_text(path, &text)?;
    Ok(Some(crs::to_wkt(&text)))
}

/// Refuses CRS text (from `path`) that is neither WKT nor `EPSG:nnnn`.
pub(crate) fn check_crs_text(path: &Path, text: &str) -> Result<(), IoError> {
    if crs::readable(text) {
        return Ok(());
    }
    let head: String = text.trim().chars().take(60).collect();
    Err(IoError::Crs {
        path: path.to_path_buf(),
        msg: format!(
            "the CRS text `{head}{}` is not WKT (nor EPSG:nnnn) that granava can read; replace it with the CRS's WKT (e.g. `gdalsrsinfo -o wkt1 EPSG:2056 > {}`), or delete it to read the data without a CRS",
            if text.trim().chars().count() > 60 {
                "…"
            } else {
                ""
            },
            path.file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
        ),
    })
}

/// Largest elevation magnitude a DEM may hold (m): above Everest and below the deepest trench
/// by a margin, so only a wrong unit, a missing NODATA value or a damaged file exceed it.
pub const MAX_ABS_ELEVATION_M: f64 = 9000.0;

/// Reads a DEM: `.asc` (ESRI ASCII grid, CRS from a sidecar `.prj`) or `.tif`/`.tiff` (GeoTIFF).
/// NODATA cells become NaN; a grid that is all NODATA is refused since it cannot be terrain,
/// and so is an elevation beyond ±[`MAX_ABS_ELEVATION_M`] (named by its row and column).
pub fn read_dem(path: &Path) -> Result<Raster<f64>, IoError> {
    let r = read_raster(path)?;
    // Degrees or feet taken for metres give a wrong result (or a diverging one) without a word.
    if let Some(wkt) = r.geom.crs_wkt.as_deref() {
        crs::check_metric(wkt).map_err(|msg| IoError::Crs {
            path: path.to_path_buf(),
            msg,
        })?;
    }
    if !r.data.iter().any(|v| v.is_finite()) {
        return Err(IoError::AllNoData {
            path: path.to_path_buf(),
        });
    }
    if let Some(c) = r
        .data
        .iter()
        .position(|z| z.is_finite() && z.abs() > MAX_ABS_ELEVATION_M)
    {
        let g = &r.geom;
        let (i, j) = (c % g.ncols, c / g.ncols);
        // Rows as the file counts them: 1 at the top (north).
        return Err(IoError::NotPhysical {
            path: path.to_path_buf(),
            msg: format!(
                "elevation {} m at row {}, column {} (counting from 1 at the top left) is not physical (|z| > {MAX_ABS_ELEVATION_M} m); is it a missing NODATA value, or in the wrong unit?",
                r.data[c],
                g.nrows - j,
                i + 1
            ),
        });
    }
    Ok(r)
}

/// Reads any raster like [`read_dem`] but accepts an all-NODATA grid (e.g. an empty result).
pub fn read_raster(path: &Path) -> Result<Raster<f64>, IoError> {
    if !path.exists() {
        return Err(IoError::NotFound {
            path: path.to_path_buf(),
        });
    }
    match ext_lower(path).as_str() {
        "asc" => ascii::read_ascii(path),
        "tif" | "tiff" => geotiff::read_geotiff(path),
        ext => Err(IoError::UnsupportedExtension {
            path: path.to_path_buf(),
            ext: ext.to_string(),
            expected: "give a raster as .asc (ESRI ASCII grid) or .tif/.tiff (GeoTIFF)",
        }),
    }
}

/// What a raster's band holds, for GIS software: a GeoTIFF carries it in GDAL's metadata tag,
/// which GDAL and QGIS show as the band's description and unit.
#[derive(Clone, Debug, PartialEq)]
pub struct Band {
    /// What the values are, in words (`peak pressure over the run`).
    pub description: String,
    /// Their unit as written after a number (`kPa`, `m/s`; `1` for a fraction).
    pub unit: String,
}

/// Writes a raster; NaN is written as NODATA -9999. See [`ascii::write_ascii`] and
/// [`geotiff::write_geotiff`] for the sidecar files that carry the CRS.
pub fn write_raster(path: &Path, r: &Raster<f64>, fmt: RasterFormat) -> Result<(), IoError> {
    write_raster_band(path, r, fmt, None)
}

/// [`write_raster`] with what the band holds ([`Band`]; an ESRI ASCII grid has no place for it).
pub fn write_raster_band(
    path: &Path,
    r: &Raster<f64>,
    fmt: RasterFormat,
    band: Option<&Band>,
) -> Result<(), IoError> {
    let g = &r.geom;
    let bad = |msg: String| IoError::BadRaster {
        path: path.to_path_buf(),
        msg,
    };
    if g.ncols == 0 || g.nrows == 0 {
        return Err(bad(format!("empty grid {}×{}", g.ncols, g.nrows)));
    }
    if r.data.len() != g.len() {
        return Err(bad(format!(
            "{} values for a {}×{} grid (expected {})",
            r.data.len(),
            g.ncols,
            g.nrows,
            g.len()
        )));
    }
    if !(g.cell.is_finite() && g.cell > 0.0 && g.x_min.is_finite() && g.y_min.is_finite()) {
        return Err(bad(format!(
            "invalid geometry: cell {}, origin ({}, {})",
            g.cell, g.x_min, g.y_min
        )));
    }
    match fmt {
        RasterFormat::Ascii => ascii::write_ascii(path, r),
        RasterFormat::GeoTiff => geotiff::write_geotiff(path, r, band),
    }
}

/// Writes `bytes` to `path` atomically: readers see either the old file or the complete new one.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    write_with_atomic(path, |w| w.write_all(bytes))
}

/// Writes a CSV table (the header is the first row) to `path` atomically.
pub fn write_csv_atomic(path: &Path, rows: &[Vec<String>]) -> Result<(), IoError> {
    write_with_atomic(path, |w| {
        let mut wr = csv::Writer::from_writer(w);
        for r in rows {
            wr.write_record(r)?;
        }
        wr.flush()
    })
}

/// Writes `rows` (serde structs, one per line, their field names the header) as a CSV table,
/// atomically.
pub fn write_rows_csv_atomic<T: serde::Serialize>(path: &Path, rows: &[T]) -> Result<(), IoError> {
    write_with_atomic(path, |w| {
        let mut wr = csv::Writer::from_writer(w);
        for r in rows {
            wr.serialize(r).map_err(std::io::Error::other)?;
        }
        wr.flush()
    })
}

/// Writes through `f` into `<name>.tmp` in the same directory, then renames it over `path`, so
/// an interrupted run never leaves a truncated output. Creates missing parent directories.
pub fn write_with_atomic(
    path: &Path,
    f: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), IoError> {
    let err = |action: &'static str, e: std::io::Error| IoError::Io {
        path: path.to_path_buf(),
        action,
        source: e,
    };
    let Some(name) = path.file_name() else {
        return Err(err(
            "write the file",
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "the path has no file name",
            ),
        ));
    };
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|e| err("create its parent directory", e))?;
    }
    let mut tmp_name = name.to_os_string();
    tmp_name.push(".tmp");
    let tmp = path.with_file_name(tmp_name);
    let result = (|| -> std::io::Result<()> {
        let file = fs::File::create(&tmp)?;
        let mut w = BufWriter::new(file);
        f(&mut w)?;
        w.flush()?;
        Ok(())
    })();
    if let Err(e) = result {
        return Err(err("write the file", discard_tmp(&tmp, e)));
    }
    fs::rename(&tmp, path).map_err(|e| {
        err(
            "move the finished temporary file into place",
            discard_tmp(&tmp, e),
        )
    })?;
    outdir::note_written(path);
    Ok(())
}

/// Removes the temporary file of a failed atomic write and gives back the write's error `e`,
/// which stays the one reported: with a note appended when the temporary cannot be removed
/// either, so that a stray `<name>.tmp` is explained. One that was never created (NotFound)
/// is nothing to remove.
fn discard_tmp(tmp: &Path, e: std::io::Error) -> std::io::Error {
    match fs::remove_file(tmp) {
        Ok(()) => e,
        Err(r) if r.kind() == std::io::ErrorKind::NotFound => e,
        Err(r) => std::io::Error::new(
            e.kind(),
            format!(
                "{e} (and the temporary file {} could not be removed: {r})",
                tmp.display()
            ),
        ),
    }
}

/// `to` relative to the directory `dir` (both made absolute; symlinks resolved where they
/// exist), with `/` separators so the file reads the same everywhere.
pub fn relative_path(dir: &Path, to: &Path) -> String {
    let full = |p: &Path| {
        p.canonicalize()
            .or_else(|_| std::path::absolute(p))
            .unwrap_or_else(|_| p.to_path_buf())
    };
    let (d, t) = (full(dir), full(to));
    let dc: Vec<std::path::Component> = d.components().collect();
    let tc: Vec<std::path::Component> = t.components().collect();
    let common = dc.iter().zip(&tc).take_while(|(a, b)| a == b).count();
    if common == 0 {
        return t.to_string_lossy().into_owned();
    }
    let mut parts: Vec<String> = vec!["..".into(); dc.len() - common];
    parts.extend(
        tc[common..]
            .iter()
            .map(|c| c.as_os_str().to_string_lossy().into_owned()),
    );
    parts.join("/")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_creates_dirs_and_leaves_no_tmp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a/b/c.txt");
        write_bytes_atomic(&p, b"hello").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"hello");
        assert!(!dir.path().join("a/b/c.txt.tmp").exists());
        // A failing writer leaves the old file intact and no temporary behind.
        let e = write_with_atomic(&p, |_| Err(std::io::Error::other("boom")));
        assert!(e.is_err());
        assert_eq!(fs::read(&p).unwrap(), b"hello");
        assert!(!dir.path().join("a/b/c.txt.tmp").exists());
    }

    #[test]
    fn format_extension_and_serde() {
        assert_eq!(RasterFormat::GeoTiff.extension(), "tif");
        assert_eq!(RasterFormat::Ascii.extension(), "asc");
        let s = serde_json::to_string(&RasterFormat::GeoTiff).unwrap();
        assert_eq!(s, "\"geotiff\"");
        for name in ["\"geotiff\"", "\"geo_tiff\"", "\"tif\""] {
            let f: RasterFormat = serde_json::from_str(name).unwrap();
            assert_eq!(f, RasterFormat::GeoTiff);
        }
    }
}
