//! Single-band GeoTIFF: georeferencing from ModelPixelScale + ModelTiepoint (or an unrotated
//! ModelTransformation), NODATA from GDAL_NODATA, CRS from GeoKeys and a GDAL PAM sidecar.
//!
//! The GeoKeys name the CRS's EPSG code where one is known (GDAL and QGIS then take the full
//! definition from their database), or hold the WKT as an ESRI PE string; only a WKT the keys
//! cannot hold whole also goes to `<file>.aux.xml`, whose SRS GDAL prefers to the keys.

use super::crs::{self, CrsKind};
use super::{IoError, NODATA_OUT, read_prj, read_sidecar, write_bytes_atomic};
use granava_core::terrain::{GridGeom, Raster};
use std::fs::File;
use std::io::{BufReader, Cursor};
use std::path::{Path, PathBuf};
use tiff::ColorType;
use tiff::decoder::{Decoder, DecodingResult, Limits};
use tiff::encoder::{Compression, DeflateLevel, TiffEncoder, colortype};
use tiff::tags::Tag;

const GT_MODEL_TYPE: u16 = 1024;
const GT_RASTER_TYPE: u16 = 1025;
const GT_CITATION: u16 = 1026;
const GEOGRAPHIC_TYPE: u16 = 2048;
const PROJECTED_CS_TYPE: u16 = 3072;
const PCS_CITATION: u16 = 3073;
const USER_DEFINED: u16 = 32767;
/// ProjLinearUnitsGeoKey, and its EPSG code for the metre.
const PROJ_LINEAR_UNITS: u16 = 3076;
const EPSG_METRE: u16 = 9001;
/// GTModelTypeGeoKey's value for a geographic (latitude-longitude) model.
const MODEL_TYPE_GEOGRAPHIC: u16 = 2;
const ESRI_PE: &str = "ESRI PE String = ";

/// Path of the GDAL PAM sidecar: `dem.tif` → `dem.tif.aux.xml`.
pub fn pam_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_os_string();
    s.push(".aux.xml");
    PathBuf::from(s)
}

fn tiff_err(path: &Path, what: &str, e: tiff::TiffError) -> IoError {
    // A read past the end is a truncated file, whatever the decoder was reading then.
    if let tiff::TiffError::IoError(io) = &e
        && io.kind() == std::io::ErrorKind::UnexpectedEof
    {
        return IoError::Truncated {
            path: path.to_path_buf(),
            msg: format!("{what}: the file ends before the data its header points to"),
        };
    }
    IoError::Tiff {
        path: path.to_path_buf(),
        msg: format!(
            "{what}: {e}; re-save it as a plain single-band GeoTIFF (e.g. `gdal_translate -of GTiff -b 1`)"
        ),
    }
}

/// Reads a single-band GeoTIFF (u8/i8/u16/i16/u32/i32/u64/i64/f16/f32/f64, strips or tiles)
/// into a south-up raster; GDAL_NODATA cells and non-finite values become NaN.
pub fn read_geotiff(path: &Path) -> Result<Raster<f64>, IoError> {
    let (mut dec, (w, h)) = open_dem(path)?;
    let (ncols, nrows) = (w as usize, h as usize);
    check_size(path, &mut dec, ncols, nrows)?;
    let tags = read_tags(&mut dec, path)?;
    let geokey = |id: u16| geokey(&tags.keys, id);
    let (sx, sy, x0, y_top) = origin_and_cell(path, &tags, &geokey)?;
    let north_up = decode_samples(&mut dec, path, ncols, nrows)?;
    let data = south_up_heights(&north_up, ncols, nrows, tags.nodata);
    let crs_wkt = read_crs(path, &geokey, &tags.ascii_params)?;
    let mut geom = GridGeom::new(ncols, nrows, x0, y_top - nrows as f64 * sy, sx);
    geom.crs_wkt = crs_wkt;
    Ok(Raster { geom, data })
}

type Dec = Decoder<BufReader<File>>;

/// Refuses, before decoding, an image whose pixels (as decoded, and as f64 twice: north-up
/// and south-up) exceed the memory budget.
fn check_size(path: &Path, dec: &mut Dec, ncols: usize, nrows: usize) -> Result<(), IoError> {
    let sample = match dec.colortype() {
        Ok(ColorType::Gray(bits)) => (bits as u64).div_ceil(8).max(1),
        _ => 8,
    };
    let bytes = super::budget::product(&[ncols as u64, nrows as u64, 16 + sample]);
    super::budget::check(
        format!("a GeoTIFF of {ncols} × {nrows} pixels"),
        bytes,
        "crop or resample the DEM (e.g. `gdal_translate -srcwin` or `gdalwarp -tr`)",
    )
    .map_err(|source| IoError::TooLarge {
        path: path.to_path_buf(),
        source: Box::new(source),
    })
}

fn geo_err(path: &Path, msg: String) -> IoError {
    IoError::Tiff {
        path: path.to_path_buf(),
        msg,
    }
}

/// Opens the TIFF, reads its size and refuses anything but a single band.
fn open_dem(path: &Path) -> Result<(Dec, (u32, u32)), IoError> {
    let file = File::open(path).map_err(|e| IoError::from_io(path, "open the file", e))?;
    // The decoder's own limits are the memory budget, so that no header can make it allocate
    // beyond what `check_size` would allow.
    let (budget, _) = super::budget::budget();
    let budget = usize::try_from(budget).unwrap_or(usize::MAX);
    let mut limits = Limits::default();
    limits.decoding_buffer_size = budget;
    limits.intermediate_buffer_size = budget;
    limits.ifd_value_size = budget.min(1 << 30);
    let mut dec = Decoder::new(BufReader::new(file))
        .map_err(|e| tiff_err(path, "not a readable TIFF", e))?
        .with_limits(limits);
    let size = dec
        .dimensions()
        .map_err(|e| tiff_err(path, "cannot read the image size", e))?;
    match dec.colortype() {
        Ok(ColorType::Gray(_)) => {}
        Ok(other) => {
            return Err(geo_err(
                path,
                format!(
                    "the image has pixel layout {other:?}, but a DEM must have a single band; extract one with `gdal_translate -b 1`"
                ),
            ));
        }
        Err(e) => return Err(tiff_err(path, "unsupported pixel layout", e)),
    }
    Ok((dec, size))
}

/// The georeferencing, GeoKey and NODATA tags, as found.
struct GeoTags {
    scale: Option<Vec<f64>>,
    tie: Option<Vec<f64>>,
    transform: Option<Vec<f64>>,
    keys: Vec<u16>,
    ascii_params: String,
    nodata: Option<f64>,
}

fn read_tags(dec: &mut Dec, path: &Path) -> Result<GeoTags, IoError> {
    let tag_f64 = |dec: &mut Dec, tag: Tag| -> Result<Option<Vec<f64>>, IoError> {
        match dec.find_tag(tag) {
            Ok(Some(v)) => v
                .into_f64_vec()
                .map(Some)
                .map_err(|e| tiff_err(path, &format!("bad {tag:?}"), e)),
            Ok(None) => Ok(None),
            Err(e) => Err(tiff_err(path, &format!("cannot read {tag:?}"), e)),
        }
    };
    let scale = tag_f64(dec, Tag::ModelPixelScaleTag)?;
    let tie = tag_f64(dec, Tag::ModelTiepointTag)?;
    let transform = tag_f64(dec, Tag::ModelTransformationTag)?;
    // A tag that cannot be read from the file is an error; one of an unexpected type is
    // treated as absent (no CRS, no NODATA), since the grid itself is still usable.
    let mut find = |tag: Tag| {
        dec.find_tag(tag)
            .map_err(|e| tiff_err(path, &format!("cannot read {tag:?}"), e))
    };
    let keys: Vec<u16> = match find(Tag::GeoKeyDirectoryTag)? {
        Some(v) => v.into_u16_vec().unwrap_or_default(),
        None => Vec::new(),
    };
    let ascii_params = match find(Tag::GeoAsciiParamsTag)? {
        Some(v) => v.into_string().unwrap_or_default(),
        None => String::new(),
    };
    let nodata: Option<f64> = match find(Tag::GdalNodata)? {
        Some(v) => v.into_string().ok().and_then(|s| {
            s.trim_matches(|c: char| c == '\0' || c.is_whitespace())
                .parse()
                .ok()
        }),
        None => None,
    };
    Ok(GeoTags {
        scale,
        tie,
        transform,
        keys,
        ascii_params,
        nodata,
    })
}

/// The GeoKey `id` of a GeoKeyDirectory as (location, count, value or offset).
fn geokey(keys: &[u16], id: u16) -> Option<(u16, u16, u16)> {
    keys.get(4..)
        .unwrap_or(&[])
        .chunks_exact(4)
        .find(|k| k[0] == id)
        .map(|k| (k[1], k[2], k[3]))
}

/// Pixel width and height, west edge and north edge from the tie point and scale (or the transformation),
/// refusing rotated, flipped and non-square rasters.
fn origin_and_cell(
    path: &Path,
    tags: &GeoTags,
    geokey: &dyn Fn(u16) -> Option<(u16, u16, u16)>,
) -> Result<(f64, f64, f64, f64), IoError> {
    let (sx, sy, x0, y_top) = match (&tags.scale, &tags.tie, &tags.transform) {
        (Some(s), Some(t), _) if s.len() >= 2 && t.len() >= 6 => {
            (s[0], s[1], t[3] - t[0] * s[0], t[4] + t[1] * s[1])
        }
        (_, _, Some(m)) if m.len() >= 16 => {
            if m[1] != 0.0 || m[4] != 0.0 {
                return Err(geo_err(
                    path,
                    "the raster is rotated (ModelTransformation has shear terms); warp it north-up with `gdalwarp`".into(),
                ));
            }
            (m[0], -m[5], m[3], m[7])
        }
        _ => {
            return Err(geo_err(
                path,
                "no georeferencing (ModelPixelScale + ModelTiepoint or ModelTransformation tags); assign it, e.g. `gdal_translate -a_ullr <xmin> <ymax> <xmax> <ymin> -a_srs <crs>`".into(),
            ));
        }
    };
    if !(sx.is_finite() && sx > 0.0 && sy.is_finite() && sy > 0.0) {
        return Err(geo_err(
            path,
            format!(
                "pixel size {sx} × {sy} is not positive (the raster must be north-up); warp it with `gdalwarp`"
            ),
        ));
    }
    if (sx - sy).abs() > 1e-6 * sx.max(sy) {
        return Err(geo_err(
            path,
            format!(
                "non-square pixels ({sx} × {sy}) are not supported; resample with `gdalwarp -tr {sx} {sx}`"
            ),
        ));
    }
    if !(x0.is_finite() && y_top.is_finite()) {
        return Err(geo_err(path, "the tie point is not finite".into()));
    }
    // PixelIsPoint: the tie point is a pixel centre (GDAL shifts it by half a pixel likewise).
    let (x0, y_top) = match geokey(GT_RASTER_TYPE) {
        Some((0, _, 2)) => (x0 - 0.5 * sx, y_top + 0.5 * sy),
        _ => (x0, y_top),
    };
    Ok((sx, sy, x0, y_top))
}

/// Decodes the pixels (north-up) as f64, checking there is one sample per pixel.
fn decode_samples(
    dec: &mut Dec,
    path: &Path,
    ncols: usize,
    nrows: usize,
) -> Result<Vec<f64>, IoError> {
    let img = dec
        .read_image()
        .map_err(|e| tiff_err(path, "cannot decode the pixels", e))?;
    if ncols == 0 || nrows == 0 {
        return Err(geo_err(
            path,
            format!("the image is empty ({ncols} × {nrows} pixels)"),
        ));
    }
    let north_up = to_f64(img).ok_or_else(|| {
        geo_err(
            path,
            "unsupported sample type; convert with `gdal_translate -ot Float32`".into(),
        )
    })?;
    if north_up.len() != ncols * nrows {
        return Err(geo_err(
            path,
            format!(
                "{} samples for {ncols} × {nrows} pixels; a DEM must have exactly one band",
                north_up.len()
            ),
        ));
    }
    Ok(north_up)
}

/// Flips north-up samples to south-up rows; the NODATA value (within a relative 1e-7) and
/// non-finite samples become NaN.
fn south_up_heights(north_up: &[f64], ncols: usize, nrows: usize, nodata: Option<f64>) -> Vec<f64> {
    let tol = nodata.map(|nd| 1e-7 * nd.abs().max(1.0));
    let mut data = vec![f64::NAN; ncols * nrows];
    for (r, row) in north_up.chunks_exact(ncols).enumerate() {
        let j = nrows - 1 - r;
        for (dst, &v) in data[j * ncols..(j + 1) * ncols].iter_mut().zip(row) {
            let is_nd = match (nodata, tol) {
                (Some(nd), Some(t)) => (v - nd).abs() <= t || (nd.is_nan() && v.is_nan()),
                _ => false,
            };
            *dst = if is_nd || !v.is_finite() { f64::NAN } else { v };
        }
    }
    data
}

/// CRS, by preference: PAM sidecar WKT, a sidecar `.prj`, the EPSG code in the GeoKeys, an ESRI
/// PE string in the citation.
fn read_crs(
    path: &Path,
    geokey: &dyn Fn(u16) -> Option<(u16, u16, u16)>,
    ascii_params: &str,
) -> Result<Option<String>, IoError> {
    let pam = pam_path(path);
    if let Some(xml) = read_sidecar(&pam)?
        && let Some(wkt) = pam_srs(&xml)
    {
        super::check_crs_text(&pam, &wkt)?;
        return Ok(Some(crs::to_wkt(&wkt)));
    }
    if let Some(prj) = read_prj(&path.with_extension("prj"))? {
        return Ok(Some(prj));
    }
    let keyed = |id| match geokey(id) {
        Some((0, _, v)) if v != 0 && v != USER_DEFINED => Some(v),
        _ => None,
    };
    if let Some(code) = keyed(PROJECTED_CS_TYPE) {
        // Without a projection database the code alone says nothing of the unit: the linear
        // units key does (GDAL writes it), and a CRS in feet must not pass for one in metres.
        let wkt = crs::wkt_for_epsg(u32::from(code));
        return Ok(Some(match keyed(PROJ_LINEAR_UNITS) {
            None | Some(EPSG_METRE) => wkt,
            Some(u) => {
                let (name, f) = match u {
                    9002 => ("foot".to_string(), crs::FOOT_M.to_string()),
                    9003 => (
                        "US survey foot".to_string(),
                        crs::US_SURVEY_FOOT_M.to_string(),
                    ),
                    u => (format!("EPSG unit {u}"), "0".to_string()),
                };
                format!(r#"PROJCS["EPSG:{code}",UNIT["{name}",{f}],AUTHORITY["EPSG","{code}"]]"#)
            }
        }));
    }
    if let Some(code) = keyed(GEOGRAPHIC_TYPE) {
        return Ok(Some(match code {
            4326 => crs::wkt_for_epsg(4326),
            c => format!(r#"GEOGCS["EPSG:{c}",AUTHORITY["EPSG","{c}"]]"#),
        }));
    }
    if let Some((loc, count, off)) = geokey(PCS_CITATION)
        && loc == 34737
    {
        let (off, count) = (off as usize, count as usize);
        if let Some(s) = ascii_params.get(off..(off + count).min(ascii_params.len()))
            && let Some(wkt) = s.trim_end_matches('|').strip_prefix(ESRI_PE)
        {
            super::check_crs_text(path, wkt)?;
            return Ok(Some(wkt.to_string()));
        }
    }
    // A latitude-longitude model with no code: still degrees, still refused for a DEM.
    if keyed(GT_MODEL_TYPE) == Some(MODEL_TYPE_GEOGRAPHIC) {
        return Ok(Some(r#"GEOGCS["unnamed geographic CRS"]"#.to_string()));
    }
    Ok(None)
}

fn to_f64(img: DecodingResult) -> Option<Vec<f64>> {
    macro_rules! conv {
        ($v:expr) => {
            $v.into_iter().map(|x| x as f64).collect()
        };
    }
    Some(match img {
        DecodingResult::U8(v) => conv!(v),
        DecodingResult::U16(v) => conv!(v),
        DecodingResult::U32(v) => conv!(v),
        DecodingResult::U64(v) => conv!(v),
        DecodingResult::I8(v) => conv!(v),
        DecodingResult::I16(v) => conv!(v),
        DecodingResult::I32(v) => conv!(v),
        DecodingResult::I64(v) => conv!(v),
        DecodingResult::F32(v) => conv!(v),
        DecodingResult::F64(v) => v,
        DecodingResult::F16(v) => v.into_iter().map(|x| x.to_f64()).collect(),
    })
}

/// The WKT in `<SRS …>…</SRS>` of a PAM file, unescaped.
fn pam_srs(xml: &str) -> Option<String> {
    let start = xml.find("<SRS")?;
    let body = &xml[start + 4..];
    let body = &body[body.find('>')? + 1..];
    let end = body.find("</SRS>")?;
    let wkt = xml_unescape(body[..end].trim());
    (!wkt.is_empty()).then_some(wkt)
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&apos;")
}

fn xml_unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&apos;", "'")
        .replace("&amp;", "&")
}

/// GeoKeyDirectory (sorted entries) and GeoAsciiParams for a CRS, and whether they state it
/// whole. A known EPSG code is written as such (with the metre as linear unit, as GDAL writes
/// it); other WKT goes in as an ESRI PE string with a user-defined model type, the form GDAL
/// reads back, whole unless it is not plain ASCII or too long for the citation.
fn geokeys(wkt: Option<&str>) -> (Vec<u16>, String, bool) {
    let mut entries: Vec<[u16; 4]> = vec![[GT_RASTER_TYPE, 0, 1, 1]]; // PixelIsArea
    let mut ascii = String::new();
    let mut whole = true;
    let mut cite = |entries: &mut Vec<[u16; 4]>, key: u16, text: &str| -> bool {
        let text: String = text
            .chars()
            .map(|c| {
                if c.is_ascii() && c != '|' && c != '\0' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let (off, len) = (ascii.len(), text.len() + 1);
        if off + len >= usize::from(u16::MAX) {
            return false;
        }
        ascii.push_str(&text);
        ascii.push('|');
        entries.push([key, 34737, len as u16, off as u16]);
        true
    };
    if let Some(wkt) = wkt {
        let name = crs::name_of(wkt).unwrap_or_default();
        let code = crs::epsg_of(wkt).and_then(|c| u16::try_from(c).ok());
        match (crs::kind(wkt), code) {
            (Some(CrsKind::Projected), Some(c)) => {
                entries.push([GT_MODEL_TYPE, 0, 1, 1]);
                entries.push([PROJECTED_CS_TYPE, 0, 1, c]);
                if crs::check_metric(wkt).is_ok() {
                    entries.push([PROJ_LINEAR_UNITS, 0, 1, EPSG_METRE]);
                }
                cite(&mut entries, GT_CITATION, &name);
            }
            (Some(CrsKind::Geographic), Some(c)) => {
                entries.push([GT_MODEL_TYPE, 0, 1, 2]);
                entries.push([GEOGRAPHIC_TYPE, 0, 1, c]);
                cite(&mut entries, GT_CITATION, &name);
            }
            _ => {
                entries.push([GT_MODEL_TYPE, 0, 1, USER_DEFINED]);
                let plain = wkt.chars().all(|c| c.is_ascii() && c != '|' && c != '\0');
                whole = cite(&mut entries, PCS_CITATION, &format!("{ESRI_PE}{wkt}")) && plain;
            }
        }
    }
    entries.sort_by_key(|e| e[0]);
    let mut keys = vec![1, 1, 0, entries.len() as u16];
    keys.extend(entries.iter().flatten());
    (keys, ascii, whole)
}

/// GDAL's metadata tag (`TIFFTAG_GDAL_METADATA`): GDAL and QGIS read a band's description and
/// unit from it.
const GDAL_METADATA: u16 = 42112;

/// The GDAL metadata XML of a band's description and unit; TIFF's ASCII type holds 7-bit
/// text only, so other characters go in as XML character references.
fn gdal_metadata(band: &super::Band) -> String {
    let text = |s: &str| -> String {
        xml_escape(s)
            .chars()
            .map(|c| {
                if c.is_ascii() && c != '\0' {
                    c.to_string()
                } else {
                    format!("&#{};", u32::from(c))
                }
            })
            .collect()
    };
    format!(
        "<GDALMetadata>\n  <Item name=\"DESCRIPTION\" sample=\"0\" role=\"description\">{}</Item>\n  <Item name=\"UNITTYPE\" sample=\"0\" role=\"unittype\">{}</Item>\n</GDALMetadata>",
        text(&band.description),
        text(&band.unit)
    )
}

/// Writes a deflate-compressed f32 GeoTIFF (NaN as -9999, GDAL_NODATA set), with `band`'s
/// description and unit in GDAL's metadata tag. The CRS goes into the GeoKeys; a PAM sidecar
/// `<file>.aux.xml` is written only when they cannot state it whole (a sidecar's SRS overrides
/// the keys in GDAL, and would replace an EPSG code QGIS recognises by a custom CRS), and an
/// earlier one is removed otherwise, so a stale sidecar never survives.
pub fn write_geotiff(
    path: &Path,
    r: &Raster<f64>,
    band: Option<&super::Band>,
) -> Result<(), IoError> {
    let g = &r.geom;
    let bad = |msg: String| IoError::BadRaster {
        path: path.to_path_buf(),
        msg,
    };
    let (Ok(w), Ok(h)) = (u32::try_from(g.ncols), u32::try_from(g.nrows)) else {
        return Err(bad(format!(
            "grid {}×{} too large for TIFF",
            g.ncols, g.nrows
        )));
    };
    let mut north_up: Vec<f32> = Vec::with_capacity(g.len());
    for j in (0..g.nrows).rev() {
        north_up.extend(r.data[j * g.ncols..(j + 1) * g.ncols].iter().map(|&v| {
            if v.is_finite() {
                v as f32
            } else {
                NODATA_OUT as f32
            }
        }));
    }
    let (keys, ascii, whole) = geokeys(g.crs_wkt.as_deref());
    let mut buf = Cursor::new(Vec::new());
    let enc_err = |e: tiff::TiffError| bad(format!("TIFF encoder: {e}"));
    {
        let mut enc = TiffEncoder::new(&mut buf)
            .map_err(enc_err)?
            // The fast level: a seventh of the balanced level's work on a run's rasters (it
            // was most of a short run's output time), for files about half as large again
            // (tens of kB: mostly NODATA and zeros).
            .with_compression(Compression::Deflate(DeflateLevel::Fast));
        let mut img = enc
            .new_image::<colortype::Gray32Float>(w, h)
            .map_err(enc_err)?;
        let d = img.encoder();
        d.write_tag(Tag::ModelPixelScaleTag, &[g.cell, g.cell, 0.0][..])
            .map_err(enc_err)?;
        d.write_tag(
            Tag::ModelTiepointTag,
            &[0.0, 0.0, 0.0, g.x_min, g.y_max(), 0.0][..],
        )
        .map_err(enc_err)?;
        // Without a CRS, no GeoKeys: GDAL would make an engineering CRS of unknown unit of
        // a directory holding the raster type alone, and fail on it in `gdalinfo -json`.
        if g.crs_wkt.is_some() {
            d.write_tag(Tag::GeoKeyDirectoryTag, &keys[..])
                .map_err(enc_err)?;
        }
        if !ascii.is_empty() {
            d.write_tag(Tag::GeoAsciiParamsTag, ascii.as_str())
                .map_err(enc_err)?;
        }
        d.write_tag(Tag::GdalNodata, "-9999").map_err(enc_err)?;
        if let Some(b) = band {
            d.write_tag(Tag::Unknown(GDAL_METADATA), gdal_metadata(b).as_str())
                .map_err(enc_err)?;
        }
        img.write_data(&north_up).map_err(enc_err)?;
    }
    write_bytes_atomic(path, buf.get_ref())?;
    let pam = pam_path(path);
    match g.crs_wkt.as_deref().filter(|_| !whole) {
        Some(w) => {
            let xml = format!(
                "<PAMDataset>\n  <SRS dataAxisToSRSAxisMapping=\"1,2\">{}</SRS>\n</PAMDataset>\n",
                xml_escape(w)
            );
            write_bytes_atomic(&pam, xml.as_bytes())
        }
        None => match std::fs::remove_file(&pam) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                Err(IoError::from_io(&pam, "remove the earlier sidecar", e))
            }
            _ => Ok(()),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tiff::encoder::colortype::ColorType as EncColor;

    /// Writes a minimal georeferenced TIFF of the given sample type (north-up `data`).
    fn write_typed<C: EncColor>(path: &Path, w: u32, h: u32, data: &[C::Inner], nodata: &str)
    where
        [C::Inner]: tiff::encoder::TiffValue,
    {
        let mut buf = Cursor::new(Vec::new());
        {
            let mut enc = TiffEncoder::new(&mut buf).unwrap();
            let mut img = enc.new_image::<C>(w, h).unwrap();
            let d = img.encoder();
            d.write_tag(Tag::ModelPixelScaleTag, &[10.0, 10.0, 0.0][..])
                .unwrap();
            d.write_tag(
                Tag::ModelTiepointTag,
                &[0.0, 0.0, 0.0, 1000.0, 2000.0, 0.0][..],
            )
            .unwrap();
            let keys: [u16; 12] = [1, 1, 0, 2, 1024, 0, 1, 1, 3072, 0, 1, 31287];
            d.write_tag(Tag::GeoKeyDirectoryTag, &keys[..]).unwrap();
            d.write_tag(Tag::GdalNodata, nodata).unwrap();
            img.write_data(data).unwrap();
        }
        std::fs::write(path, buf.get_ref()).unwrap();
    }

    #[test]
    fn reads_integer_and_float_sample_types() {
        let dir = tempfile::tempdir().unwrap();
        let check = |r: Raster<f64>| {
            assert_eq!((r.geom.ncols, r.geom.nrows), (3, 2));
            assert_eq!(
                (r.geom.x_min, r.geom.y_min, r.geom.cell),
                (1000.0, 1980.0, 10.0)
            );
            // File row 0 (north) = memory row 1.
            assert_eq!(r.get(0, 1), 1.0);
            assert!(r.get(1, 1).is_nan());
            assert_eq!(r.get(2, 0), 6.0);
            assert_eq!(
                crs::epsg_of(r.geom.crs_wkt.as_deref().unwrap()),
                Some(31287)
            );
        };
        let p = dir.path().join("u8.tif");
        write_typed::<colortype::Gray8>(&p, 3, 2, &[1, 0, 3, 4, 5, 6], "0");
        check(read_geotiff(&p).unwrap());
        let p = dir.path().join("u16.tif");
        write_typed::<colortype::Gray16>(&p, 3, 2, &[1, 0, 3, 4, 5, 6], "0");
        check(read_geotiff(&p).unwrap());
        let p = dir.path().join("i16.tif");
        write_typed::<colortype::GrayI16>(&p, 3, 2, &[1, -32768, 3, 4, 5, 6], "-32768");
        check(read_geotiff(&p).unwrap());
        let p = dir.path().join("i32.tif");
        write_typed::<colortype::GrayI32>(&p, 3, 2, &[1, -9999, 3, 4, 5, 6], "-9999");
        check(read_geotiff(&p).unwrap());
        let p = dir.path().join("f64.tif");
        write_typed::<colortype::Gray64Float>(&p, 3, 2, &[1.0, f64::NAN, 3., 4., 5., 6.], "nan");
        check(read_geotiff(&p).unwrap());
    }

    #[test]
    fn rgb_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgb.tif");
        let mut buf = Cursor::new(Vec::new());
        TiffEncoder::new(&mut buf)
            .unwrap()
            .write_image::<colortype::RGB8>(1, 1, &[1, 2, 3])
            .unwrap();
        std::fs::write(&p, buf.get_ref()).unwrap();
        let e = read_geotiff(&p).unwrap_err().to_string();
        assert!(e.contains("single band"), "{e}");
    }

    #[test]
    fn custom_wkt_goes_to_pe_string() {
        let (keys, ascii, whole) = geokeys(Some(r#"PROJCS["my",PROJECTION["x"]]"#));
        assert!(whole);
        assert!(ascii.starts_with(ESRI_PE));
        assert_eq!(keys[3] as usize * 4 + 4, keys.len());
        let ids: Vec<u16> = keys[4..].chunks(4).map(|k| k[0]).collect();
        assert!(ids.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(
            pam_srs("<PAMDataset><SRS a=\"1\">A&amp;&quot;B</SRS></PAMDataset>").unwrap(),
            "A&\"B"
        );
    }
}
