//! Coordinate reference systems as WKT text: EPSG code lookup and a robust equivalence test.
//!
//! There is no projection database here, so comparison works on the WKT itself: the same file
//! exported by ESRI tools and by GDAL differs in names and layout (`MGI_Austria_Lambert` vs
//! `MGI / Austria Lambert`) yet means the same CRS, and inputs must not be refused for that.

/// A parsed WKT element: `KEYWORD[arg, …]`, a quoted string, a number or a bare word.
#[derive(Clone, Debug, PartialEq)]
enum Wkt {
    Node(String, Vec<Wkt>),
    Str(String),
    Num(f64),
    Word(String),
}

impl Wkt {
    fn key(&self) -> &str {
        match self {
            Wkt::Node(k, _) => k,
            _ => "",
        }
    }
    fn args(&self) -> &[Wkt] {
        match self {
            Wkt::Node(_, a) => a,
            _ => &[],
        }
    }
    /// Direct children with the given keyword (case-insensitive).
    fn children<'a>(&'a self, key: &'a str) -> impl Iterator<Item = &'a Wkt> + 'a {
        self.args()
            .iter()
            .filter(move |c| c.key().eq_ignore_ascii_case(key))
    }
    /// The first descendant (depth first) with one of the keywords.
    fn find(&self, keys: &[&str]) -> Option<&Wkt> {
        for c in self.args() {
            if keys.iter().any(|k| c.key().eq_ignore_ascii_case(k)) {
                return Some(c);
            }
            if let Some(f) = c.find(keys) {
                return Some(f);
            }
        }
        None
    }
    /// The quoted name, the first argument of a node.
    fn name(&self) -> Option<&str> {
        match self.args().first() {
            Some(Wkt::Str(s)) => Some(s),
            _ => None,
        }
    }
    fn num_arg(&self, k: usize) -> Option<f64> {
        match self.args().get(k) {
            Some(Wkt::Num(v)) => Some(*v),
            Some(Wkt::Str(s)) => s.trim().parse().ok(),
            _ => None,
        }
    }
}

struct Parser<'a> {
    s: &'a [u8],
    i: usize,
}

impl Parser<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }
    fn peek(&mut self) -> Option<u8> {
        self.ws();
        self.s.get(self.i).copied()
    }
    fn item(&mut self, depth: usize) -> Option<Wkt> {
        if depth > 64 {
            return None;
        }
        match self.peek()? {
            b'"' => {
                self.i += 1;
                let mut out = Vec::new();
                loop {
                    let c = *self.s.get(self.i)?;
                    self.i += 1;
                    if c == b'"' {
                        // A doubled quote is an escaped quote.
                        if self.s.get(self.i) == Some(&b'"') {
                            self.i += 1;
                            out.push(b'"');
                            continue;
                        }
                        break;
                    }
                    out.push(c);
                }
                Some(Wkt::Str(String::from_utf8_lossy(&out).into_owned()))
            }
            c if c.is_ascii_digit() || c == b'-' || c == b'+' || c == b'.' => {
                let st = self.i;
                while self.i < self.s.len()
                    && (self.s[self.i].is_ascii_alphanumeric() || b"+-.".contains(&self.s[self.i]))
                {
                    self.i += 1;
                }
                std::str::from_utf8(&self.s[st..self.i])
                    .ok()?
                    .parse()
                    .ok()
                    .map(Wkt::Num)
            }
            c if c.is_ascii_alphabetic() || c == b'_' => {
                let st = self.i;
                while self.i < self.s.len()
                    && (self.s[self.i].is_ascii_alphanumeric() || self.s[self.i] == b'_')
                {
                    self.i += 1;
                }
                let word = String::from_utf8_lossy(&self.s[st..self.i]).into_owned();
                match self.peek() {
                    Some(open @ (b'[' | b'(')) => {
                        self.i += 1;
                        let close = if open == b'[' { b']' } else { b')' };
                        let mut args = Vec::new();
                        if self.peek() == Some(close) {
                            self.i += 1;
                            return Some(Wkt::Node(word.to_ascii_uppercase(), args));
                        }
                        loop {
                            args.push(self.item(depth + 1)?);
                            match self.peek()? {
                                b',' => self.i += 1,
                                c if c == close => {
                                    self.i += 1;
                                    break;
                                }
                                _ => return None,
                            }
                        }
                        Some(Wkt::Node(word.to_ascii_uppercase(), args))
                    }
                    _ => Some(Wkt::Word(word)),
                }
            }
            _ => None,
        }
    }
}

fn parse(wkt: &str) -> Option<Wkt> {
    let mut p = Parser {
        s: wkt.as_bytes(),
        i: 0,
    };
    let root = p.item(0)?;
    (p.peek().is_none() && matches!(root, Wkt::Node(..))).then_some(root)
}

/// Lower-case letters and digits only: `MGI_Austria_Lambert` and `MGI / Austria Lambert` agree.
fn norm_name(s: &str) -> String {
    s.chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .map(|c| c.to_ascii_lowercase())
        .collect()
}

/// CRS names of common ESRI and GDAL/EPSG spellings (normalised by [`norm_name`]) and their
/// EPSG codes, for `.prj` files that carry no AUTHORITY (ESRI writes none).
const KNOWN_NAMES: &[(&str, u32)] = &[
    ("mgiaustrialambert", 31287),
    ("mgiaustriagkwest", 31254),
    ("mgiaustriagkcentral", 31255),
    ("mgiaustriagkeast", 31256),
    ("ch1903lv03", 21781),
    ("ch1903lv95", 2056),
    ("etrs1989utmzone32n", 25832),
    ("etrs89utmzone32n", 25832),
    ("etrs1989utmzone33n", 25833),
    ("etrs89utmzone33n", 25833),
    ("wgs1984utmzone32n", 32632),
    ("wgs84utmzone32n", 32632),
    ("wgs1984utmzone33n", 32633),
    ("wgs84utmzone33n", 32633),
    ("etrs1989laea", 3035),
    ("etrs89extendedlaeaeurope", 3035),
    ("etrs89laeaeurope", 3035),
    ("gcswgs1984", 4326),
    ("wgs84", 4326),
];

/// EPSG:31287 (MGI / Austria Lambert) as GDAL writes it in WKT1.
const WKT_31287: &str = r#"PROJCS["MGI / Austria Lambert",GEOGCS["MGI",DATUM["Militar_Geographische_Institut",SPHEROID["Bessel 1841",6377397.155,299.1528128,AUTHORITY["EPSG","7004"]],AUTHORITY["EPSG","6312"]],PRIMEM["Greenwich",0,AUTHORITY["EPSG","8901"]],UNIT["degree",0.0174532925199433,AUTHORITY["EPSG","9122"]],AUTHORITY["EPSG","4312"]],PROJECTION["Lambert_Conformal_Conic_2SP"],PARAMETER["latitude_of_origin",47.5],PARAMETER["central_meridian",13.3333333333333],PARAMETER["standard_parallel_1",49],PARAMETER["standard_parallel_2",46],PARAMETER["false_easting",400000],PARAMETER["false_northing",400000],UNIT["metre",1,AUTHORITY["EPSG","9001"]],AXIS["Easting",EAST],AXIS["Northing",NORTH],AUTHORITY["EPSG","31287"]]"#;

/// EPSG:4326 (WGS 84) in WKT1.
const WKT_4326: &str = r#"GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563,AUTHORITY["EPSG","7030"]],AUTHORITY["EPSG","6326"]],PRIMEM["Greenwich",0,AUTHORITY["EPSG","8901"]],UNIT["degree",0.0174532925199433,AUTHORITY["EPSG","9122"]],AUTHORITY["EPSG","4326"]]"#;

/// WKT for an EPSG code found in a file (GeoTIFF key, GeoJSON `crs`). Without a projection
/// database only a few codes get full WKT; others get a minimal placeholder that still carries
/// the code, so [`epsg_of`] and [`crs_equivalent`] work on it.
pub fn wkt_for_epsg(code: u32) -> String {
    match code {
        31287 => WKT_31287.to_string(),
        4326 => WKT_4326.to_string(),
        _ => format!(r#"PROJCS["EPSG:{code}",AUTHORITY["EPSG","{code}"]]"#),
    }
}

/// EPSG code stated by the root `AUTHORITY["EPSG",…]` / `ID["EPSG",…]` (nested ones belong to
/// the datum or unit, not the CRS).
fn authority_code(root: &Wkt) -> Option<u32> {
    root.args().iter().find_map(|c| {
        if !(c.key() == "AUTHORITY" || c.key() == "ID") {
            return None;
        }
        match c.args() {
            [Wkt::Str(auth), code, ..] if auth.eq_ignore_ascii_case("EPSG") => match code {
                Wkt::Num(v) if *v >= 1.0 && v.fract() == 0.0 && *v < 1e9 => Some(*v as u32),
                Wkt::Str(s) => s.trim().parse().ok(),
                _ => None,
            },
            _ => None,
        }
    })
}

/// `wkt` with its EPSG code stated at the root (`AUTHORITY["EPSG","nnnn"]` in WKT1, `ID` in
/// WKT2) where [`epsg_of`] knows the code but the text does not say it, as in an ESRI `.prj`:
/// GDAL then reports the code and QGIS recognises the CRS instead of showing a custom one.
/// Anything else (no code known, `EPSG:nnnn`, text that does not parse) is returned as it is.
pub fn with_authority(wkt: &str) -> String {
    let t = wkt.trim();
    let Some(root) = parse(t) else {
        return wkt.to_string();
    };
    if authority_code(&root).is_some() {
        return wkt.to_string();
    }
    let (Some(code), Some(body)) = (epsg_of(t), t.strip_suffix(']')) else {
        return wkt.to_string();
    };
    match kind_of(&root) {
        CrsKind::Other => wkt.to_string(),
        _ if root.key().ends_with("CS") => format!(r#"{body},AUTHORITY["EPSG","{code}"]]"#),
        _ => format!(r#"{body},ID["EPSG",{code}]]"#),
    }
}

/// EPSG code of a CRS: from `EPSG:nnnn`, from the root AUTHORITY/ID of the WKT, or else from a
/// short table of well-known CRS names (ESRI `.prj` files carry no authority).
pub fn epsg_of(wkt: &str) -> Option<u32> {
    let t = wkt.trim();
    if let Some(code) = t.strip_prefix("EPSG:").or_else(|| t.strip_prefix("epsg:")) {
        return code.trim().parse().ok();
    }
    let root = parse(t)?;
    authority_code(&root).or_else(|| {
        let name = norm_name(root.name()?);
        KNOWN_NAMES
            .iter()
            .find(|(n, _)| *n == name)
            .map(|&(_, c)| c)
    })
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum CrsKind {
    Projected,
    Geographic,
    Other,
}

fn kind_of(root: &Wkt) -> CrsKind {
    match root.key() {
        "PROJCS" | "PROJCRS" | "PROJECTEDCRS" => CrsKind::Projected,
        "GEOGCS" | "GEOGCRS" | "GEOGRAPHICCRS" => CrsKind::Geographic,
        _ => CrsKind::Other,
    }
}

/// Whether the WKT is projected or geographic (`None` if it does not parse).
pub(crate) fn kind(wkt: &str) -> Option<CrsKind> {
    parse(wkt).map(|r| kind_of(&r))
}

/// The CRS name (first argument of the root element).
pub(crate) fn name_of(wkt: &str) -> Option<String> {
    parse(wkt).and_then(|r| r.name().map(str::to_string))
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-8 * a.abs().max(b.abs()).max(1.0)
}

/// Projection method name, normalised; `_1SP`/`_2SP` suffixes dropped since the parameters
/// compared alongside make the distinction.
fn projection_of(root: &Wkt) -> Option<String> {
    let p = root.children("PROJECTION").next()?;
    let n = norm_name(p.name()?);
    Some(
        n.strip_suffix("2sp")
            .or_else(|| n.strip_suffix("1sp"))
            .unwrap_or(&n)
            .to_string(),
    )
}

/// WKT1 projection parameters, names normalised, defaults filled in for the ones commonly omitted.
fn params_of(root: &Wkt) -> Option<Vec<(String, f64)>> {
    let mut v = Vec::new();
    for p in root.children("PARAMETER") {
        v.push((norm_name(p.name()?), p.num_arg(1)?));
    }
    for (name, default) in [
        ("falseeasting", 0.0),
        ("falsenorthing", 0.0),
        ("scalefactor", 1.0),
    ] {
        if !v.iter().any(|(n, _)| n == name) {
            v.push((name.to_string(), default));
        }
    }
    v.sort_by(|a, b| a.0.cmp(&b.0));
    Some(v)
}

fn spheroid_of(root: &Wkt) -> Option<(f64, f64)> {
    let s = root.find(&["SPHEROID", "ELLIPSOID"])?;
    Some((s.num_arg(1)?, s.num_arg(2)?))
}

fn linear_unit_of(root: &Wkt) -> Option<f64> {
    root.children("UNIT").next()?.num_arg(1)
}

/// Whether two WKT strings describe the same CRS. True when they are equal up to whitespace and
/// case, have the same EPSG code (stated, or by a known name), have the same normalised name, or
/// (WKT1) the same projection, parameters, ellipsoid and unit. Differing EPSG codes, kinds
/// (projected vs geographic) or contradicting parameters make it false; so does unparsable WKT
/// that is not textually equal.
pub fn crs_equivalent(a: &str, b: &str) -> bool {
    let squash = |s: &str| -> String {
        s.chars()
            .filter(|c| !c.is_whitespace())
            .map(|c| c.to_ascii_lowercase())
            .collect()
    };
    if squash(a) == squash(b) {
        return true;
    }
    let (Some(ra), Some(rb)) = (parse(a.trim()), parse(b.trim())) else {
        return false;
    };
    if kind_of(&ra) != kind_of(&rb) {
        return false;
    }
    if let (Some(ea), Some(eb)) = (epsg_of(a), epsg_of(b)) {
        return ea == eb;
    }
    // Numeric comparison, where both sides have the pieces to compare.
    let numeric = match (projection_of(&ra), projection_of(&rb)) {
        (Some(pa), Some(pb)) => {
            let same_params = match (params_of(&ra), params_of(&rb)) {
                (Some(xa), Some(xb)) => {
                    xa.len() == xb.len()
                        && xa
                            .iter()
                            .zip(&xb)
                            .all(|((na, va), (nb, vb))| na == nb && close(*va, *vb))
                }
                _ => false,
            };
            let same_sph = match (spheroid_of(&ra), spheroid_of(&rb)) {
                (Some((a1, f1)), Some((a2, f2))) => close(a1, a2) && close(f1, f2),
                (None, None) => true,
                _ => false,
            };
            let same_unit = match (linear_unit_of(&ra), linear_unit_of(&rb)) {
                (Some(u1), Some(u2)) => close(u1, u2),
                _ => true,
            };
            Some(pa == pb && same_params && same_sph && same_unit)
        }
        _ => None,
    };
    if numeric == Some(false) {
        return false;
    }
    let generic = |n: &str| n.is_empty() || n == "unknown" || n == "unnamed" || n == "custom";
    let (na, nb) = (
        ra.name().map(norm_name).unwrap_or_default(),
        rb.name().map(norm_name).unwrap_or_default(),
    );
    if na == nb && !generic(&na) {
        return true;
    }
    numeric == Some(true)
}

/// Metres per US survey foot: exactly 1200/3937.
pub const US_SURVEY_FOOT_M: f64 = 1200.0 / 3937.0;
/// Metres per international foot.
pub const FOOT_M: f64 = 0.3048;

/// Whether `text` (a `.prj`, a PAM `<SRS>`, a GeoTIFF citation) is a CRS granava can read:
/// WKT that parses, or `EPSG:nnnn`. Text that is neither is refused rather than carried on
/// into every output's `.prj`, where GIS software would choke on it.
pub fn readable(text: &str) -> bool {
    let t = text.trim();
    if let Some(code) = t.strip_prefix("EPSG:").or_else(|| t.strip_prefix("epsg:")) {
        return code.trim().parse::<u32>().is_ok_and(|c| c > 0);
    }
    parse(t).is_some()
}

/// `text` as WKT: `EPSG:nnnn` becomes [`wkt_for_epsg`], WKT is kept as it is.
pub fn to_wkt(text: &str) -> String {
    let t = text.trim();
    match t
        .strip_prefix("EPSG:")
        .or_else(|| t.strip_prefix("epsg:"))
        .and_then(|c| c.trim().parse::<u32>().ok())
    {
        Some(code) => wkt_for_epsg(code),
        None => t.to_string(),
    }
}

/// The horizontal CRS of a compound one (`COMPD_CS`/`COMPOUNDCRS`), else the root itself.
fn horizontal(root: &Wkt) -> &Wkt {
    if matches!(root.key(), "COMPD_CS" | "COMPOUNDCRS") {
        for c in root.args() {
            if matches!(
                c.key(),
                "PROJCS"
                    | "PROJCRS"
                    | "PROJECTEDCRS"
                    | "GEOGCS"
                    | "GEOGCRS"
                    | "GEOGRAPHICCRS"
                    | "GEODCRS"
                    | "GEODETICCRS"
            ) {
                return c;
            }
        }
    }
    root
}

/// The CRS's own length unit as (name, metres per unit): WKT1's root `UNIT`, WKT2's root
/// `LENGTHUNIT` or that of its axes. The units inside the base CRS or the conversion's
/// parameters are not the CRS's and are not looked at. `None` where none is stated.
fn crs_unit(h: &Wkt) -> Option<(String, Option<f64>)> {
    let direct = h
        .args()
        .iter()
        .find(|c| matches!(c.key(), "UNIT" | "LENGTHUNIT"));
    let on_axis = || {
        h.children("AXIS")
            .flat_map(|a| a.args())
            .find(|c| matches!(c.key(), "UNIT" | "LENGTHUNIT"))
    };
    let u = direct.or_else(on_axis)?;
    Some((u.name().unwrap_or("unnamed").to_string(), u.num_arg(1)))
}

/// Refuses a DEM's CRS in which the solver's metres would be wrong: a geographic CRS (degrees,
/// which the solver would take for metres) and a projected one whose length unit is not the
/// metre (feet). The message says what was found and the fix. A CRS with no stated unit (an
/// EPSG placeholder) is taken as metres, as are `EPSG:nnnn` and WKT that does not parse (see
/// [`readable`] for the latter).
///
/// A DEM in feet is refused rather than converted: the `.prj` states the horizontal unit only,
/// and whether the elevations are in feet too cannot be told from it, while the release
/// polygons, thalweg and outputs would all have to follow the same conversion.
pub fn check_metric(text: &str) -> Result<(), String> {
    let Some(root) = parse(text.trim()) else {
        return Ok(());
    };
    let h = horizontal(&root);
    let name = h.name().unwrap_or("unnamed").to_string();
    let reproject = "reproject the DEM to a projected CRS in metres (e.g. UTM: `gdalwarp -t_srs EPSG:326NN dem.tif dem_utm.tif`, NN the UTM zone) and give the release areas and other inputs in that CRS";
    if matches!(
        h.key(),
        "GEOGCS" | "GEOGCRS" | "GEOGRAPHICCRS" | "GEODCRS" | "GEODETICCRS" | "GEOCCS"
    ) {
        return Err(format!(
            "the CRS `{name}` is geographic: its coordinates and cell size are degrees, which the solver would take for metres; {reproject}"
        ));
    }
    let Some((unit, factor)) = crs_unit(h) else {
        return Ok(());
    };
    let Some(f) = factor.filter(|f| f.is_finite() && *f > 0.0) else {
        return Err(format!(
            "the CRS `{name}` states its unit `{unit}` without a valid conversion to metres; {reproject}"
        ));
    };
    if (f - 1.0).abs() <= 1e-9 {
        return Ok(());
    }
    let which = if (f - US_SURVEY_FOOT_M).abs() <= 1e-9 {
        " (US survey foot, 1200/3937 m)".to_string()
    } else if (f - FOOT_M).abs() <= 1e-9 {
        " (international foot, 0.3048 m)".to_string()
    } else if (f - std::f64::consts::PI / 180.0).abs() <= 1e-6 {
        " (an angle: degrees)".to_string()
    } else {
        String::new()
    };
    Err(format!(
        "the CRS `{name}` measures in `{unit}` = {f} m{which}, not metres: granava reads coordinates, cell size and elevations in metres and does not convert them (a `.prj` does not say whether the elevations are in feet too); {reproject}; if the elevations are in feet too, convert them (e.g. `gdal_calc.py -A dem.tif --calc=\"A*{f}\" --outfile=dem_m.tif`)"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const ESRI_31287: &str = r#"PROJCS["MGI_Austria_Lambert",GEOGCS["GCS_MGI",DATUM["D_MGI",SPHEROID["Bessel_1841",6377397.155,299.1528128]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]],PROJECTION["Lambert_Conformal_Conic"],PARAMETER["False_Easting",400000.0],PARAMETER["False_Northing",400000.0],PARAMETER["Central_Meridian",13.3333333333333],PARAMETER["Standard_Parallel_1",49.0],PARAMETER["Standard_Parallel_2",46.0],PARAMETER["Latitude_Of_Origin",47.5],UNIT["Meter",1.0]]"#;

    #[test]
    fn epsg_codes() {
        assert_eq!(epsg_of(WKT_31287), Some(31287));
        assert_eq!(epsg_of(ESRI_31287), Some(31287));
        assert_eq!(epsg_of("EPSG:2056"), Some(2056));
        assert_eq!(epsg_of(&wkt_for_epsg(25832)), Some(25832));
        // A nested authority (the unit's) is not the CRS's.
        assert_eq!(
            epsg_of(r#"PROJCS["x",UNIT["metre",1,AUTHORITY["EPSG","9001"]]]"#),
            None
        );
        assert_eq!(epsg_of("not wkt"), None);
    }

    #[test]
    fn esri_and_gdal_spellings_are_equivalent() {
        assert!(crs_equivalent(ESRI_31287, WKT_31287));
        assert!(crs_equivalent(
            ESRI_31287,
            &ESRI_31287.to_lowercase().replace(',', ", ")
        ));
        // Renamed but numerically identical.
        let renamed = ESRI_31287.replace("MGI_Austria_Lambert", "my_lambert");
        assert!(crs_equivalent(&renamed, WKT_31287));
        // A different false easting is a different CRS.
        let shifted = renamed.replace("False_Easting\",400000.0", "False_Easting\",500000.0");
        assert!(!crs_equivalent(&shifted, WKT_31287));
        assert!(!crs_equivalent(WKT_31287, WKT_4326));
        assert!(!crs_equivalent(&wkt_for_epsg(25832), &wkt_for_epsg(25833)));
        assert!(!crs_equivalent("garbage", "other garbage"));
    }

    #[test]
    fn metric_check() {
        assert!(check_metric(WKT_31287).is_ok());
        assert!(check_metric(ESRI_31287).is_ok());
        assert!(check_metric(&wkt_for_epsg(25832)).is_ok());
        let e = check_metric(WKT_4326).unwrap_err();
        assert!(e.contains("geographic") && e.contains("reproject"), "{e}");
        let ft = ESRI_31287.replace(
            r#"UNIT["Meter",1.0]"#,
            r#"UNIT["Foot_US",0.3048006096012192]"#,
        );
        let e = check_metric(&ft).unwrap_err();
        assert!(
            e.contains("US survey foot") && e.contains("reproject"),
            "{e}"
        );
        // WKT2: the unit on the axes, not the conversion's parameters'.
        let wkt2 = r#"PROJCRS["x",BASEGEOGCRS["g",DATUM["d",ELLIPSOID["e",6378137,298.2,LENGTHUNIT["metre",1]]],ANGLEUNIT["degree",0.0174532925199433]],CONVERSION["c",METHOD["TM"],PARAMETER["False easting",0,LENGTHUNIT["metre",1]]],CS[Cartesian,2],AXIS["easting",east,LENGTHUNIT["US survey foot",0.304800609601219]],AXIS["northing",north,LENGTHUNIT["US survey foot",0.304800609601219]]]"#;
        assert!(check_metric(wkt2).unwrap_err().contains("US survey foot"));
        assert!(
            check_metric(&wkt2.replace("US survey foot\",0.304800609601219", "metre\",1")).is_ok()
        );
        assert!(readable("EPSG:2056") && readable(WKT_31287) && !readable("hello world"));
    }
}
