//! ESRI ASCII grid (`.asc`) with an optional sidecar `.prj` holding the CRS as WKT.
//!
//! The file is north-up (first data row is the northern edge); memory is south-up, so rows are
//! flipped. Error messages count rows and columns the way the file does: 1-based, row 1 north.

use super::{IoError, NODATA_OUT, read_prj, read_text, write_bytes_atomic, write_with_atomic};
use granava_core::terrain::{GridGeom, Raster};
use std::path::Path;

const KEYS_HELP: &str = "an ESRI ASCII grid starts with the lines `ncols`, `nrows`, \
`xllcorner` (or `xllcenter`), `yllcorner` (or `yllcenter`), `cellsize` and optionally `NODATA_value`";

/// Reads an ESRI ASCII grid and its sidecar `.prj` (if any) into a south-up raster.
pub fn read_ascii(path: &Path) -> Result<Raster<f64>, IoError> {
    let text = read_text(path)?;
    let mut r = parse_ascii(&text, path)?;
    r.geom.crs_wkt = read_prj(&path.with_extension("prj"))?;
    Ok(r)
}

/// One `key value` header line.
struct Entry<'a> {
    key: &'a str,
    val: &'a str,
    line: usize,
}

/// The header keys, lower-case; an entry's slot in [`Header::entries`] is its index here.
const KNOWN: [&str; 11] = [
    "ncols",
    "nrows",
    "xllcorner",
    "xllcenter",
    "yllcorner",
    "yllcenter",
    "cellsize",
    "dx",
    "dy",
    "nodata_value",
    "nodata",
];

fn head_err(path: &Path, line: usize, msg: String) -> IoError {
    IoError::AsciiHeader {
        path: path.to_path_buf(),
        line,
        msg,
    }
}

fn data_err(path: &Path, msg: String) -> IoError {
    IoError::AsciiData {
        path: path.to_path_buf(),
        msg,
    }
}

/// The header lines as read, before their values are checked.
struct Header<'a> {
    path: &'a Path,
    entries: [Option<Entry<'a>>; 11],
    /// Line number of the first data line (where a missing key is reported).
    data_line: usize,
    /// Byte offset of the first data line.
    data_offset: usize,
}

/// The checked header: grid size, origin, cell size and the NODATA value.
struct GridHeader {
    ncols: usize,
    nrows: usize,
    x_min: f64,
    y_min: f64,
    cell: f64,
    nodata: f64,
}

/// Parses the text of an ESRI ASCII grid; `path` is only used in error messages.
pub fn parse_ascii(text: &str, path: &Path) -> Result<Raster<f64>, IoError> {
    let header = scan_header(text, path)?;
    let h = header.check()?;
    let data = read_data(text, header.data_offset, &h, path)?;
    Ok(Raster {
        geom: GridGeom::new(h.ncols, h.nrows, h.x_min, h.y_min, h.cell),
        data,
    })
}

/// Reads the `key value` lines up to the first line that starts with a number, refusing unknown,
/// valueless, over-long and repeated keys.
fn scan_header<'a>(text: &'a str, path: &'a Path) -> Result<Header<'a>, IoError> {
    let mut entries: [Option<Entry>; 11] = Default::default();
    let mut offset = 0;
    let mut line_no = 0;
    while offset < text.len() {
        let rest = &text[offset..];
        let line_len = rest.find('\n').map_or(rest.len(), |i| i + 1);
        let line = &rest[..line_len];
        let mut toks = line.split_ascii_whitespace();
        let Some(key) = toks.next() else {
            line_no += 1;
            offset += line_len;
            continue;
        };
        if key.parse::<f64>().is_ok() {
            break; // first data line
        }
        line_no += 1;
        let lower = key.to_ascii_lowercase();
        let Some(slot) = KNOWN.iter().position(|k| *k == lower) else {
            return Err(head_err(
                path,
                line_no,
                format!("unknown key `{key}`; {KEYS_HELP}"),
            ));
        };
        let Some(val) = toks.next() else {
            return Err(head_err(
                path,
                line_no,
                format!("`{key}` has no value; write `{key} <number>`"),
            ));
        };
        if let Some(extra) = toks.next() {
            return Err(head_err(
                path,
                line_no,
                format!(
                    "unexpected `{extra}` after `{key} {val}`; write one key and one value per line"
                ),
            ));
        }
        if let Some(prev) = &entries[slot] {
            return Err(head_err(
                path,
                line_no,
                format!(
                    "`{key}` given twice (first on line {}); keep one",
                    prev.line
                ),
            ));
        }
        entries[slot] = Some(Entry {
            key,
            val,
            line: line_no,
        });
        offset += line_len;
    }
    Ok(Header {
        path,
        entries,
        data_line: line_no + 1,
        data_offset: offset,
    })
}

impl Header<'_> {
    /// Checks the values in the order ncols, nrows, cell size, x origin, y origin, NODATA, so
    /// the first error reported does not depend on the order of the lines.
    fn check(&self) -> Result<GridHeader, IoError> {
        let ncols = self.count("ncols")?;
        let nrows = self.count("nrows")?;
        let cell = self.cell_size()?;
        let x_min = self.origin("xllcorner", "xllcenter", cell)?;
        let y_min = self.origin("yllcorner", "yllcenter", cell)?;
        let nodata = self.nodata()?;
        Ok(GridHeader {
            ncols,
            nrows,
            x_min,
            y_min,
            cell,
            nodata,
        })
    }

    fn err(&self, line: usize, msg: String) -> IoError {
        head_err(self.path, line, msg)
    }

    fn get(&self, name: &str) -> Option<&Entry<'_>> {
        KNOWN
            .iter()
            .position(|k| *k == name)
            .and_then(|i| self.entries[i].as_ref())
    }

    fn num(&self, e: &Entry) -> Result<f64, IoError> {
        e.val.parse::<f64>().map_err(|_| {
            self.err(
                e.line,
                format!("`{}` value `{}` is not a number", e.key, e.val),
            )
        })
    }

    fn required(&self, name: &str) -> Result<&Entry<'_>, IoError> {
        self.get(name).ok_or_else(|| {
            self.err(
                self.data_line,
                format!("the header has no `{name}` before the data start; {KEYS_HELP}"),
            )
        })
    }

    fn count(&self, name: &str) -> Result<usize, IoError> {
        let e = self.required(name)?;
        let v = self.num(e)?;
        if v.is_finite() && v >= 1.0 && v.fract() == 0.0 && v <= 1e9 {
            Ok(v as usize)
        } else {
            Err(self.err(
                e.line,
                format!(
                    "`{}` must be a positive whole number, got `{}`",
                    e.key, e.val
                ),
            ))
        }
    }

    fn positive(&self, e: &Entry) -> Result<f64, IoError> {
        let v = self.num(e)?;
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(
                e.line,
                format!(
                    "`{}` must be a positive number of metres, got `{}`",
                    e.key, e.val
                ),
            ))
        }
    }

    /// `cellsize`, or equal `dx` and `dy` (with a `cellsize` that agrees, if given).
    fn cell_size(&self) -> Result<f64, IoError> {
        match (self.get("cellsize"), self.get("dx"), self.get("dy")) {
            (Some(c), None, None) => self.positive(c),
            (c, Some(dx), Some(dy)) => {
                let (vx, vy) = (self.positive(dx)?, self.positive(dy)?);
                if (vx - vy).abs() > 1e-9 * vx.max(vy) {
                    return Err(self.err(
                        dy.line,
                        format!(
                            "non-square cells (dx {vx} ≠ dy {vy}) are not supported; resample the DEM to square cells (e.g. `gdalwarp -tr {vx} {vx}`)"
                        ),
                    ));
                }
                if let Some(c) = c {
                    let vc = self.positive(c)?;
                    if (vc - vx).abs() > 1e-9 * vx {
                        return Err(self.err(
                            c.line,
                            format!(
                                "`cellsize` {vc} disagrees with `dx`/`dy` {vx}; keep only one of them"
                            ),
                        ));
                    }
                }
                Ok(vx)
            }
            (_, Some(d), None) | (_, None, Some(d)) => Err(self.err(
                d.line,
                format!(
                    "`{}` is given without its partner; give both `dx` and `dy` (equal), or `cellsize`",
                    d.key
                ),
            )),
            (None, None, None) => Err(self.err(
                self.data_line,
                format!("the header has no `cellsize`; {KEYS_HELP}"),
            )),
        }
    }

    /// The lower-left corner coordinate, from the `corner` key or half a cell below `center`.
    fn origin(&self, corner: &str, center: &str, cell: f64) -> Result<f64, IoError> {
        let finite = |e: &Entry| -> Result<f64, IoError> {
            let v = self.num(e)?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(self.err(
                    e.line,
                    format!("`{}` must be a finite coordinate, got `{}`", e.key, e.val),
                ))
            }
        };
        match (self.get(corner), self.get(center)) {
            (Some(e), None) => finite(e),
            (None, Some(e)) => Ok(finite(e)? - 0.5 * cell),
            (Some(_), Some(e)) => Err(self.err(
                e.line,
                format!("both `{corner}` and `{center}` given; keep one"),
            )),
            (None, None) => Err(self.err(
                self.data_line,
                format!("the header has neither `{corner}` nor `{center}`; {KEYS_HELP}"),
            )),
        }
    }

    /// `NODATA_value` or `nodata`; [`NODATA_OUT`] when neither is given.
    fn nodata(&self) -> Result<f64, IoError> {
        match (self.get("nodata_value"), self.get("nodata")) {
            (Some(_), Some(e)) => Err(self.err(
                e.line,
                "both `NODATA_value` and `nodata` given; keep one".into(),
            )),
            (Some(e), None) | (None, Some(e)) => self.num(e),
            (None, None) => Ok(NODATA_OUT),
        }
    }
}

/// Reads the `ncols × nrows` values after the header into a south-up array, NODATA as NaN.
fn read_data(
    text: &str,
    data_offset: usize,
    h: &GridHeader,
    path: &Path,
) -> Result<Vec<f64>, IoError> {
    let (ncols, nrows, nodata) = (h.ncols, h.nrows, h.nodata);
    let data_text = &text[data_offset..];
    let n = ncols.checked_mul(nrows).ok_or_else(|| {
        head_err(
            path,
            1,
            format!("`ncols` × `nrows` = {ncols} × {nrows} is too large"),
        )
    })?;
    let line_of = |tok: &str| line_of(text, tok);
    let count_msg = |found: usize| {
        format!(
            "expected ncols × nrows = {ncols} × {nrows} = {n} values, found {found}; fix the header or the data"
        )
    };
    // Each value takes at least two bytes (digit + separator), so a header promising more than
    // that is refused before allocating for it.
    if n > data_text.len() / 2 + 1 {
        let found = data_text.split_ascii_whitespace().count();
        return Err(data_err(path, count_msg(found)));
    }

    super::budget::check(
        format!("an ESRI ASCII grid of {ncols} × {nrows} cells"),
        (n as u64).checked_mul(8),
        "crop or resample the DEM",
    )
    .map_err(|source| IoError::TooLarge {
        path: path.to_path_buf(),
        source: Box::new(source),
    })?;
    let mut data = vec![f64::NAN; n];
    let mut k = 0usize;
    let (mut row, mut col) = (0usize, 0usize); // file order: row 0 = north
    let mut first_extra: Option<&str> = None;
    for tok in data_text.split_ascii_whitespace() {
        if k >= n {
            first_extra.get_or_insert(tok);
            k += 1;
            continue;
        }
        let z = parse_value(text, tok, (row, col), nodata, path)?;
        data[(nrows - 1 - row) * ncols + col] = z;
        k += 1;
        col += 1;
        if col == ncols {
            col = 0;
            row += 1;
        }
    }
    if k < n {
        return Err(data_err(
            path,
            format!(
                "{}; the data end after row {}, column {}",
                count_msg(k),
                if col == 0 { row } else { row + 1 },
                if col == 0 { ncols } else { col }
            ),
        ));
    }
    if let Some(tok) = first_extra {
        return Err(data_err(
            path,
            format!(
                "{}; the extra values start at line {}",
                count_msg(k),
                line_of(tok)
            ),
        ));
    }
    Ok(data)
}

/// The value `tok` at file row and column `at` (0-based) as a height, NaN for NODATA.
fn parse_value(
    text: &str,
    tok: &str,
    at: (usize, usize),
    nodata: f64,
    path: &Path,
) -> Result<f64, IoError> {
    let bad = |what: &str| {
        data_err(
            path,
            format!(
                "value `{tok}` at row {}, column {} (line {}) is {what}",
                at.0 + 1,
                at.1 + 1,
                line_of(text, tok)
            ),
        )
    };
    let v = tok
        .parse::<f64>()
        .map_err(|_| bad("not a number; replace it with a height or the NODATA value"))?;
    cell_value(v, nodata).ok_or_else(|| {
        bad(&format!(
            "not finite; write missing cells as the NODATA value ({nodata})"
        ))
    })
}

/// A file value as a height: NaN where it matches the NODATA value (within a relative 1e-7, or
/// both NaN); `None` for a non-finite value that is not the NODATA value.
fn cell_value(v: f64, nodata: f64) -> Option<f64> {
    if v.is_finite() {
        let tol = 1e-7 * nodata.abs().max(1.0);
        Some(if (v - nodata).abs() <= tol {
            f64::NAN
        } else {
            v
        })
    } else if v.is_nan() && nodata.is_nan() {
        Some(f64::NAN)
    } else {
        None
    }
}

/// The 1-based line of `tok`, a slice of `text`.
fn line_of(text: &str, tok: &str) -> usize {
    let at = (tok.as_ptr() as usize).saturating_sub(text.as_ptr() as usize);
    text.as_bytes()[..at.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// Writes an ESRI ASCII grid (NaN as -9999, values in shortest round-trip form), and the CRS to
/// a sidecar `.prj` when known, with its EPSG code stated ([`super::crs::with_authority`]), so
/// that QGIS recognises it and [`read_ascii`] gets the same CRS back.
pub fn write_ascii(path: &Path, r: &Raster<f64>) -> Result<(), IoError> {
    let g = &r.geom;
    write_with_atomic(path, |w| {
        writeln!(w, "ncols        {}", g.ncols)?;
        writeln!(w, "nrows        {}", g.nrows)?;
        writeln!(w, "xllcorner    {}", g.x_min)?;
        writeln!(w, "yllcorner    {}", g.y_min)?;
        writeln!(w, "cellsize     {}", g.cell)?;
        writeln!(w, "NODATA_value {NODATA_OUT}")?;
        let mut line = String::with_capacity(g.ncols * 10);
        for j in (0..g.nrows).rev() {
            line.clear();
            for (i, &v) in r.data[j * g.ncols..(j + 1) * g.ncols].iter().enumerate() {
                use std::fmt::Write as _;
                if i > 0 {
                    line.push(' ');
                }
                let v = if v.is_finite() { v } else { NODATA_OUT };
                // Writing to a String cannot fail.
                let _ = write!(line, "{v}");
            }
            line.push('\n');
            w.write_all(line.as_bytes())?;
        }
        Ok(())
    })?;
    if let Some(wkt) = &g.crs_wkt {
        let text = super::crs::with_authority(wkt);
        write_bytes_atomic(&path.with_extension("prj"), text.as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Raster<f64>, IoError> {
        parse_ascii(s, Path::new("t.asc"))
    }

    #[test]
    fn flips_rows_and_maps_nodata() {
        let r = parse(
            "NCOLS 2\nnrows 2\nxllcenter 1\nyllcorner 0\ncellsize 2\nnodata_value -1\n1 2\n3 -1\n",
        )
        .unwrap();
        assert_eq!(r.geom.x_min, 0.0);
        // Row 0 in memory is the south row, the last in the file.
        assert_eq!(r.get(0, 0), 3.0);
        assert!(r.get(1, 0).is_nan());
        assert_eq!(r.get(0, 1), 1.0);
        assert_eq!(r.get(1, 1), 2.0);
    }

    #[test]
    fn default_nodata_and_equal_dx_dy() {
        let r =
            parse("ncols 1\nnrows 2\nxllcorner 0\nyllcorner 0\ndx 5\ndy 5\n-9999\n7\n").unwrap();
        assert_eq!(r.geom.cell, 5.0);
        assert_eq!(r.get(0, 0), 7.0);
        assert!(r.get(0, 1).is_nan());
    }

    #[test]
    fn nan_nodata_is_allowed_when_declared() {
        let r = parse(
            "ncols 2\nnrows 1\nxllcorner 0\nyllcorner 0\ncellsize 1\nNODATA_value nan\nnan 4\n",
        )
        .unwrap();
        assert!(r.get(0, 0).is_nan());
        assert_eq!(r.get(1, 0), 4.0);
    }

    #[test]
    fn error_positions_are_file_rows() {
        let e = parse("ncols 3\nnrows 2\nxllcorner 0\nyllcorner 0\ncellsize 1\n1 2 3\n4 x 6\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("row 2, column 2") && e.contains("line 7"), "{e}");
    }
}
