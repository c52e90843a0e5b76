//! Per-cell integer accumulators of an ensemble, and the partial accumulator file (`.gvpart`)
//! that shards, checkpoints and `granava merge` exchange.
//!
//! Only integers are accumulated — exceedance counts per (field, threshold) and cell, histogram
//! bin counts per (field, cell) — so adding members in any order, on any number of threads or
//! in any number of parts gives the same bits. Memory is fixed by the grid, not by the number
//! of members: exceedance counts are dense `u32` per cell; histograms live in 16 × 16-cell tiles
//! allocated only where some member reached the field's floor.
//!
//! # Histogram bins
//!
//! Bin edges are fixed per field ([`crate::hazard::Field::bins`]): `e_k = floor · 10^(k/per_decade)`,
//! k = 0..=bins. Stored bin `b` (0-based) counts values in `[e_b, e_{b+1})`; the last stored bin
//! also takes every value ≥ e_bins (overflow). Values below `floor` (not reached) are not stored:
//! their count is the number of successful members minus the stored counts.
//!
//! # File format (version 1)
//!
//! ```text
//! 8 bytes   magic "GVPART\r\n"
//! u32 LE    format version (1)
//! u64 LE    header length H
//! H bytes   header, JSON (PartHeader: granava version, config hash, ensemble path, members,
//!           member range, shard, grid, thresholds, histogram bins, counts, member rows)
//! u64 LE    payload length P
//! P bytes   payload: for each threshold, ncols·nrows u32 LE counts (row 0 = south);
//!           for each histogram field, u32 LE number of tiles, then per tile its u32 LE index
//!           and 256·(bins) u32 LE counts (cell-major within the tile, row-major tiles)
//! u32 LE    CRC-32 of header and payload
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{Field, HazardError};
use granava_core::solver::Outcome;
use granava_core::terrain::GridGeom;

pub const MAGIC: &[u8; 8] = b"GVPART\r\n";
pub const FORMAT_VERSION: u32 = 1;
/// Tile side (cells) of the histogram storage.
pub const TILE: usize = 16;

/// Fixed logarithmic histogram bins of a field.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bins {
    /// Lower edge of the first bin; values below it are "not reached".
    pub floor: f64,
    pub per_decade: u32,
    /// Number of bins (the last also holds the overflow).
    pub bins: u32,
}

impl Bins {
    /// Bin of `v`, None below the floor (or NaN).
    #[inline]
    pub fn bin(&self, v: f64) -> Option<usize> {
        if !(v >= self.floor) {
            return None;
        }
        let b = ((v / self.floor).log10() * self.per_decade as f64).floor();
        Some((b.max(0.0) as usize).min(self.bins as usize - 1))
    }

    /// Edge k (k = 0..=bins).
    pub fn edge(&self, k: f64) -> f64 {
        self.floor * 10f64.powf(k / self.per_decade as f64)
    }

    /// The value below which a fraction q of `n` members lies, given the stored counts of a
    /// cell: 0 where that rank falls among the members below the floor; log-linear
    /// interpolation within a bin otherwise.
    pub fn percentile(&self, counts: &[u32], n: u64, q: f64) -> f64 {
        let stored: u64 = counts.iter().map(|c| *c as u64).sum();
        let below = n.saturating_sub(stored) as f64;
        let r = q * n as f64;
        if r <= below || n == 0 {
            return 0.0;
        }
        let mut cum = below;
        for (b, &c) in counts.iter().enumerate() {
            let c = c as f64;
            if c > 0.0 && cum + c >= r {
                let frac = ((r - cum) / c).clamp(0.0, 1.0);
                return self.edge(b as f64 + frac);
            }
            cum += c;
        }
        self.edge(self.bins as f64)
    }
}

/// One member's line of `members.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MemberRow {
    pub member: usize,
    /// "ok" or "failed".
    pub status: String,
    /// Why it failed (empty when ok).
    pub reason: String,
    pub params: Vec<f64>,
    pub posterior_row: Option<usize>,
    pub runout_m: Option<f64>,
    /// Released plus inflow volume (m³).
    pub released_m3: Option<f64>,
    /// Final volume, flowing and deposited (m³), with what was entrained.
    pub final_volume_m3: Option<f64>,
    pub deposited_m3: Option<f64>,
    pub max_speed_m_s: Option<f64>,
    pub max_depth_m: Option<f64>,
    /// Volume that left the terrain (m³: across the DEM's edge and into NODATA) and its
    /// fraction of what the member set moving (`solver::Budget::outflow_fraction`).
    #[serde(default)]
    pub outflow_m3: Option<f64>,
    #[serde(default)]
    pub outflow_fraction: Option<f64>,
    /// Wall time of the member (s): informative only, never used by the maps.
    pub wall_s: f64,
}

impl MemberRow {
    pub fn ok(&self) -> bool {
        self.status == "ok"
    }
}

/// Grid geometry as stored in a partial file (the CRS is not: it comes from the scene).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridHeader {
    pub ncols: usize,
    pub nrows: usize,
    pub x_min: f64,
    pub y_min: f64,
    pub cell: f64,
}

impl GridHeader {
    pub fn of(g: &GridGeom) -> Self {
        Self {
            ncols: g.ncols,
            nrows: g.nrows,
            x_min: g.x_min,
            y_min: g.y_min,
            cell: g.cell,
        }
    }
    pub fn cells(&self) -> usize {
        self.ncols * self.nrows
    }
    /// [`GridHeader::cells`], None when it overflows (a corrupt header).
    pub fn cells_checked(&self) -> Option<usize> {
        self.ncols.checked_mul(self.nrows)
    }
}

/// What the accumulators are laid out for.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    pub grid: GridHeader,
    pub thresholds: Vec<(Field, f64)>,
    pub hists: Vec<(Field, Bins)>,
}

impl Layout {
    fn tiles(&self) -> (usize, usize) {
        (
            self.grid.ncols.div_ceil(TILE),
            self.grid.nrows.div_ceil(TILE),
        )
    }
}

/// The accumulated counts of a set of members.
#[derive(Clone, Debug)]
pub struct Accum {
    pub layout: Layout,
    /// Per threshold, per cell: members whose field exceeds the threshold.
    pub exceed: Vec<Vec<u32>>,
    /// Per histogram field, per tile: `TILE²·bins` counts, or None where nothing was stored.
    pub hist: Vec<Vec<Option<Vec<u32>>>>,
    /// Every member done (ok or failed), by index.
    pub rows: BTreeMap<usize, MemberRow>,
}

impl Accum {
    pub fn new(layout: Layout) -> Self {
        let n = layout.grid.cells();
        let (tx, ty) = layout.tiles();
        Self {
            exceed: vec![vec![0; n]; layout.thresholds.len()],
            hist: vec![vec![None; tx * ty]; layout.hists.len()],
            rows: BTreeMap::new(),
            layout,
        }
    }

    pub fn n_ok(&self) -> u64 {
        self.rows.values().filter(|r| r.ok()).count() as u64
    }

    pub fn n_failed(&self) -> u64 {
        self.rows.len() as u64 - self.n_ok()
    }

    /// Adds a member: its row, and (when it succeeded) its outcome's fields.
    pub fn add(&mut self, row: MemberRow, outcome: Option<&Outcome>) {
        debug_assert!(!self.rows.contains_key(&row.member));
        if let Some(o) = outcome {
            for (t, &(f, thr)) in self.layout.thresholds.iter().enumerate() {
                for (c, v) in self.exceed[t].iter_mut().zip(f.values(o)) {
                    *c += (*v > thr) as u32;
                }
            }
            let g = self.layout.grid;
            let (tx, _) = self.layout.tiles();
            for (h, &(f, bins)) in self.layout.hists.iter().enumerate() {
                let nb = bins.bins as usize;
                for (c, v) in f.values(o).iter().enumerate() {
                    let Some(b) = bins.bin(*v) else { continue };
                    let (i, j) = (c % g.ncols, c / g.ncols);
                    let tile = (j / TILE) * tx + i / TILE;
                    let local = (j % TILE) * TILE + i % TILE;
                    let t = self.hist[h][tile].get_or_insert_with(|| vec![0; TILE * TILE * nb]);
                    t[local * nb + b] += 1;
                }
            }
        }
        self.rows.insert(row.member, row);
    }

    /// Adds another accumulator of the same layout (checked by the caller).
    pub fn merge(&mut self, o: &Accum) {
        for (a, b) in self.exceed.iter_mut().zip(&o.exceed) {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
        for (a, b) in self.hist.iter_mut().zip(&o.hist) {
            for (ta, tb) in a.iter_mut().zip(b) {
                if let Some(tb) = tb {
                    match ta {
                        Some(ta) => {
                            for (x, y) in ta.iter_mut().zip(tb) {
                                *x += y;
                            }
                        }
                        None => *ta = Some(tb.clone()),
                    }
                }
            }
        }
        for (k, r) in &o.rows {
            self.rows.insert(*k, r.clone());
        }
    }

    /// Histogram counts of cell c for histogram h (None: nothing stored, all below the floor).
    pub fn cell_hist(&self, h: usize, c: usize) -> Option<&[u32]> {
        let g = self.layout.grid;
        let (tx, _) = self.layout.tiles();
        let (i, j) = (c % g.ncols, c / g.ncols);
        let nb = self.layout.hists[h].1.bins as usize;
        let t = self.hist[h][(j / TILE) * tx + i / TILE].as_ref()?;
        let local = (j % TILE) * TILE + i % TILE;
        Some(&t[local * nb..(local + 1) * nb])
    }

    /// Bytes held by the counters (for the report).
    pub fn counter_bytes(&self) -> usize {
        let e: usize = self.exceed.iter().map(|v| v.len() * 4).sum();
        let h: usize = self
            .hist
            .iter()
            .flat_map(|t| t.iter().flatten())
            .map(|t| t.len() * 4)
            .sum();
        e + h
    }
}

/// The JSON header of a partial file.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartHeader {
    pub granava_version: String,
    /// Hash of the resolved ensemble, hex.
    pub config_hash: String,
    /// The ensemble file (absolute) and its member count (after `--members`).
    pub ensemble: String,
    pub members: usize,
    /// Member range [start, end) this part is responsible for.
    pub range: [usize; 2],
    /// (K, N) for a shard.
    pub shard: Option<[usize; 2]>,
    /// False for a checkpoint (some members of the range may not be done yet).
    pub complete: bool,
    pub layout: Layout,
    pub tile: usize,
    pub n_ok: u64,
    pub n_failed: u64,
    pub param_names: Vec<String>,
    pub rows: Vec<MemberRow>,
    /// The contents of the ensemble's input files when the part was written (to name the
    /// file that changed when the configuration hash differs).
    #[serde(default)]
    pub inputs: Vec<granava_files::config::InputDigest>,
    /// The configuration as hashed (`Ensemble::canonical`): to name the setting that differs
    /// when a checkpoint or part is of another configuration.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub canonical: Option<String>,
}

/// A partial file read back.
#[derive(Debug)]
pub struct Part {
    pub header: PartHeader,
    pub accum: Accum,
}

fn crc(header: &[u8], payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(header);
    h.update(payload);
    h.finalize()
}

/// Serialises an accumulator with its header (rows taken from the accumulator).
pub fn encode(mut header: PartHeader, acc: &Accum) -> Vec<u8> {
    header.rows = acc.rows.values().cloned().collect();
    header.n_ok = acc.n_ok();
    header.n_failed = acc.n_failed();
    header.layout = acc.layout.clone();
    header.tile = TILE;
    // JSON cannot hold a path that is not UTF-8 (the command line refuses those at the
    // start): a library caller gets such input paths written lossy, never a panic.
    let hj = serde_json::to_vec(&header).unwrap_or_else(|_| {
        for i in &mut header.inputs {
            i.path = i.path.to_string_lossy().into_owned().into();
        }
        serde_json::to_vec(&header).unwrap_or_default()
    });
    let mut payload: Vec<u8> = Vec::with_capacity(acc.counter_bytes() + 64);
    for e in &acc.exceed {
        for c in e {
            payload.extend_from_slice(&c.to_le_bytes());
        }
    }
    for tiles in &acc.hist {
        let present = tiles.iter().filter(|t| t.is_some()).count() as u32;
        payload.extend_from_slice(&present.to_le_bytes());
        for (k, t) in tiles.iter().enumerate() {
            if let Some(t) = t {
                payload.extend_from_slice(&(k as u32).to_le_bytes());
                for c in t {
                    payload.extend_from_slice(&c.to_le_bytes());
                }
            }
        }
    }
    let mut out = Vec::with_capacity(hj.len() + payload.len() + 32);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(hj.len() as u64).to_le_bytes());
    out.extend_from_slice(&hj);
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&payload);
    out.extend_from_slice(&crc(&hj, &payload).to_le_bytes());
    out
}

/// What is wrong with a partial file's bytes (see [`decode`]). The causes (I/O, JSON) are in
/// the message and not `source`s, so that the CLI prints them once.
#[derive(Debug, thiserror::Error)]
pub enum PartError {
    #[error("cannot read the partial file: {0}")]
    Read(std::io::Error),
    #[error("not a granava partial file (too short for its magic number)")]
    TooShort,
    #[error("not a granava partial file (wrong magic number)")]
    WrongMagic,
    #[error(
        "truncated partial file: {len} bytes, but its {what} needs {need} more from byte {at} (was the file copied or written completely?)"
    )]
    Truncated {
        len: usize,
        what: &'static str,
        need: usize,
        at: usize,
    },
    #[error("partial file format version {0}; this granava reads version {FORMAT_VERSION}")]
    Version(u32),
    #[error("{0} unexpected bytes after the checksum (corrupt file)")]
    TrailingBytes(usize),
    #[error(
        "checksum mismatch (stored {stored:08x}, computed {actual:08x}): the file is corrupt; rerun its shard"
    )]
    Checksum { stored: u32, actual: u32 },
    #[error("unreadable header: {0}")]
    Header(serde_json::Error),
    #[error("tile size {0} (expected {TILE})")]
    TileSize(usize),
    #[error("bad histogram tile index {0}")]
    TileIndex(usize),
    #[error("payload longer than its layout (corrupt file)")]
    PayloadTooLong,
    #[error("member {member} lies outside the part's range {start}..{end}")]
    MemberOutside {
        member: usize,
        start: usize,
        end: usize,
    },
    #[error("member {0} is listed twice")]
    MemberTwice(usize),
    #[error("member counts disagree with the member rows (corrupt file)")]
    CountsDisagree,
    #[error(
        "its layout ({cells} cells, {maps} exceedance maps) needs {need} payload bytes, but the payload has {have} (corrupt file)"
    )]
    LayoutTooLarge {
        cells: usize,
        maps: usize,
        need: u128,
        have: usize,
    },
    #[error("{0}")]
    Budget(String),
    #[error(
        "{what} count {count} at cell {cell} is above the part's {n_ok} successful members (corrupt or hand-edited file); rerun its shard"
    )]
    CountAboveMembers {
        what: String,
        cell: usize,
        count: u64,
        n_ok: u64,
    },
}

/// Reads and checks a partial file: magic, version, lengths (truncation), checksum, layout.
pub fn read_part(path: &Path) -> Result<Part, HazardError> {
    let bad = |problem: PartError| HazardError::Part {
        path: path.to_path_buf(),
        problem,
    };
    let bytes = std::fs::read(path).map_err(|e| bad(PartError::Read(e)))?;
    decode(&bytes).map_err(bad)
}

struct Cursor<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], PartError> {
        if self.b.len() - self.at < n {
            return Err(PartError::Truncated {
                len: self.b.len(),
                what,
                need: n,
                at: self.at,
            });
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u32(&mut self, what: &'static str) -> Result<u32, PartError> {
        Ok(u32::from_le_bytes(
            self.take(4, what)?.try_into().expect("4 bytes"),
        ))
    }
    fn u64(&mut self, what: &'static str) -> Result<u64, PartError> {
        Ok(u64::from_le_bytes(
            self.take(8, what)?.try_into().expect("8 bytes"),
        ))
    }
}

/// Decodes a partial file's bytes.
pub fn decode(bytes: &[u8]) -> Result<Part, PartError> {
    let mut c = Cursor { b: bytes, at: 0 };
    let magic = c.take(8, "magic number").map_err(|_| PartError::TooShort)?;
    if magic != MAGIC {
        return Err(PartError::WrongMagic);
    }
    let ver = c.u32("format version")?;
    if ver != FORMAT_VERSION {
        return Err(PartError::Version(ver));
    }
    let hl = c.u64("header length")? as usize;
    let hj = c.take(hl, "header")?;
    let pl = c.u64("payload length")? as usize;
    let payload = c.take(pl, "payload")?;
    let stored = c.u32("checksum")?;
    if c.at != bytes.len() {
        return Err(PartError::TrailingBytes(bytes.len() - c.at));
    }
    let actual = crc(hj, payload);
    if stored != actual {
        return Err(PartError::Checksum { stored, actual });
    }
    let header: PartHeader = serde_json::from_slice(hj).map_err(PartError::Header)?;
    if header.tile != TILE {
        return Err(PartError::TileSize(header.tile));
    }
    let layout = header.layout.clone();
    // The header's layout sizes the accumulators: its exceedance counts alone must fit the
    // payload, or a few bytes of header could ask for any amount of memory.
    let cells = layout.grid.cells_checked();
    let need = cells.map(|c| c as u128 * layout.thresholds.len() as u128 * 4);
    if cells.is_none_or(|c| c == 0)
        || need.is_none_or(|n| n > payload.len() as u128)
        || layout
            .hists
            .iter()
            .any(|(_, b)| b.bins == 0 || b.bins > 10_000)
    {
        return Err(PartError::LayoutTooLarge {
            cells: cells.unwrap_or(usize::MAX),
            maps: layout.thresholds.len(),
            need: need.unwrap_or(u128::MAX),
            have: payload.len(),
        });
    }
    // Histogram tiles are indexed per 16 × 16 cells even where none is stored.
    let index_bytes = granava_files::io::budget::product(&[
        cells.unwrap_or(0) as u64 / (TILE * TILE) as u64 + 1,
        layout.hists.len() as u64,
        std::mem::size_of::<Option<Vec<u32>>>() as u64,
    ]);
    granava_files::io::budget::check(
        format!(
            "the histogram index of a partial file's {} cells",
            cells.unwrap_or(0)
        ),
        index_bytes,
        "this is a corrupt file unless its grid really is that large",
    )
    .map_err(|e| PartError::Budget(e.to_string()))?;
    let mut acc = Accum::new(layout.clone());
    let mut p = Cursor { b: payload, at: 0 };
    for e in acc.exceed.iter_mut() {
        let raw = p.take(e.len() * 4, "exceedance counts")?;
        for (x, ch) in e.iter_mut().zip(raw.chunks_exact(4)) {
            *x = u32::from_le_bytes(ch.try_into().expect("4 bytes"));
        }
    }
    for (h, (_, bins)) in layout.hists.iter().enumerate() {
        let ntiles = acc.hist[h].len();
        let present = p.u32("tile count")? as usize;
        let per = TILE * TILE * bins.bins as usize;
        for _ in 0..present {
            let k = p.u32("tile index")? as usize;
            if k >= ntiles || acc.hist[h][k].is_some() {
                return Err(PartError::TileIndex(k));
            }
            let raw = p.take(per * 4, "histogram tile")?;
            acc.hist[h][k] = Some(
                raw.chunks_exact(4)
                    .map(|ch| u32::from_le_bytes(ch.try_into().expect("4 bytes")))
                    .collect(),
            );
        }
    }
    if p.at != payload.len() {
        return Err(PartError::PayloadTooLong);
    }
    for r in &header.rows {
        if r.member < header.range[0] || r.member >= header.range[1] {
            return Err(PartError::MemberOutside {
                member: r.member,
                start: header.range[0],
                end: header.range[1],
            });
        }
        if acc.rows.insert(r.member, r.clone()).is_some() {
            return Err(PartError::MemberTwice(r.member));
        }
    }
    if acc.n_ok() != header.n_ok || acc.n_failed() != header.n_failed {
        return Err(PartError::CountsDisagree);
    }
    check_counts(&acc)?;
    Ok(Part { header, accum: acc })
}

/// Checks that no cell counts more members than succeeded: an exceedance count, or the sum
/// of a cell's histogram bins, above `n_ok` would make a probability above 1.
fn check_counts(acc: &Accum) -> Result<(), PartError> {
    let n_ok = acc.n_ok();
    for (t, e) in acc.exceed.iter().enumerate() {
        if let Some((cell, &c)) = e.iter().enumerate().find(|(_, c)| **c as u64 > n_ok) {
            let (f, v) = acc.layout.thresholds[t];
            return Err(PartError::CountAboveMembers {
                what: format!("exceedance ({} > {v})", f.name()),
                cell,
                count: c as u64,
                n_ok,
            });
        }
    }
    let g = acc.layout.grid;
    for (h, (f, _)) in acc.layout.hists.iter().enumerate() {
        for c in 0..g.cells() {
            if let Some(bins) = acc.cell_hist(h, c) {
                let sum: u64 = bins.iter().map(|b| *b as u64).sum();
                if sum > n_ok {
                    return Err(PartError::CountAboveMembers {
                        what: format!("histogram ({})", f.name()),
                        cell: c,
                        count: sum,
                        n_ok,
                    });
                }
            }
        }
    }
    Ok(())
}

/// Writes index sets as ranges: "3, 7–9, 12".
pub fn ranges_text(idx: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut k = 0;
    while k < idx.len() {
        let start = idx[k];
        let mut end = start;
        while k + 1 < idx.len() && idx[k + 1] == end + 1 {
            k += 1;
            end = idx[k];
        }
        out.push(if start == end {
            format!("{start}")
        } else {
            format!("{start}–{end}")
        });
        k += 1;
    }
    out.join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> Layout {
        Layout {
            grid: GridHeader {
                ncols: 37,
                nrows: 21,
                x_min: 0.0,
                y_min: 0.0,
                cell: 5.0,
            },
            thresholds: vec![(Field::PeakDepthM, 0.5)],
            hists: vec![(Field::PeakDepthM, Field::PeakDepthM.bins())],
        }
    }

    fn row(member: usize) -> MemberRow {
        MemberRow {
            member,
            status: "ok".into(),
            reason: String::new(),
            params: vec![],
            posterior_row: None,
            runout_m: None,
            released_m3: None,
            final_volume_m3: None,
            deposited_m3: None,
            max_speed_m_s: None,
            max_depth_m: None,
            outflow_m3: None,
            outflow_fraction: None,
            wall_s: 0.0,
        }
    }

    #[test]
    fn bins_cover_the_range_and_percentiles_stay_in_their_bin() {
        let b = Field::PeakDepthM.bins();
        assert_eq!(b.bin(0.005), None);
        assert_eq!(b.bin(0.01), Some(0));
        assert_eq!(b.bin(1e9), Some(b.bins as usize - 1));
        for v in [0.0123, 0.5, 1.0, 2.7, 33.0] {
            let k = b.bin(v).unwrap();
            let mut c = vec![0u32; b.bins as usize];
            c[k] = 1;
            let p = b.percentile(&c, 1, 0.5);
            assert!(p >= b.edge(k as f64) && p <= b.edge(k as f64 + 1.0));
            assert!(v >= b.edge(k as f64) * (1.0 - 1e-12) && v < b.edge(k as f64 + 1.0));
            // Three members below the floor: the median is 0.
            assert_eq!(b.percentile(&c, 4, 0.5), 0.0);
        }
    }

    #[test]
    fn encode_decode_round_trip_and_detect_damage() {
        let mut a = Accum::new(layout());
        a.rows.insert(0, row(0));
        a.exceed[0][5] = 1;
        let mut tile = vec![0; TILE * TILE * Field::PeakDepthM.bins().bins as usize];
        tile[0] = 1;
        a.hist[0][3] = Some(tile);
        let h = PartHeader {
            granava_version: "x".into(),
            config_hash: "0".into(),
            ensemble: "e".into(),
            members: 1,
            range: [0, 1],
            shard: None,
            complete: true,
            layout: layout(),
            tile: TILE,
            n_ok: 0,
            n_failed: 0,
            param_names: vec![],
            rows: vec![],
            inputs: vec![],
            canonical: None,
        };
        let bytes = encode(h, &a);
        let p = decode(&bytes).unwrap();
        assert_eq!(p.accum.exceed, a.exceed);
        assert_eq!(p.accum.hist, a.hist);
        assert!(
            decode(&bytes[..bytes.len() - 1])
                .unwrap_err()
                .to_string()
                .contains("truncated")
        );
        let mut bad = bytes.clone();
        bad[40] ^= 1;
        assert!(decode(&bad).is_err());
        // A count above the members (with a valid checksum) is refused: a probability > 1.
        let mut over = a.clone();
        over.exceed[0][5] = 2;
        let h = decode(&bytes).unwrap().header;
        let e = decode(&encode(h, &over)).unwrap_err().to_string();
        assert!(e.contains("above the part's 1 successful members"), "{e}");
        assert_eq!(ranges_text(&[1, 2, 3, 7, 9, 10]), "1–3, 7, 9–10");
    }

    #[test]
    fn shards_split_the_members_into_contiguous_blocks() {
        for m in [1usize, 7, 12, 1000] {
            for n in 1..=m.min(9) {
                let mut next = 0;
                for k in 1..=n {
                    let r = crate::hazard::shard_range(m, k, n);
                    assert_eq!(r.start, next);
                    next = r.end;
                }
                assert_eq!(next, m);
            }
        }
        assert_eq!(crate::hazard::shard_range(12, 2, 3), 4..8);
    }
}
