//! `granava import avaframe AVADIR --out SCENE.toml`: an AvaFrame avalanche directory
//! (`AVADIR/Inputs/`: one DEM, `REL/`, and optionally `ENT/`, `RES/`, `DAM/`, `SECREL/`,
//! `LINES/`) turned into granava scene files, one per release file (AvaFrame runs every file in
//! `REL/` as its own scenario). Forests (`RES/`), dams (`DAM/`) and secondary releases
//! (`SECREL/`) keep AvaFrame's defaults; what has no granava equivalent is named in the scene's comments rather than
//! guessed. Each scene written is resolved once before the command reports success.

use std::path::{Path, PathBuf};

use granava_files::config;
use granava_files::io::{self, FileError};

/// An AvaFrame directory's inputs, found by AvaFrame's folder conventions.
#[derive(Clone, Debug, PartialEq)]
pub struct AvaFrameInputs {
    /// The directory given (the one holding `Inputs/`).
    pub dir: PathBuf,
    /// The DEM: the only `.asc` / `.tif` directly in `Inputs/`.
    pub dem: PathBuf,
    /// `Inputs/REL/*.shp`, sorted: one scenario each.
    pub releases: Vec<PathBuf>,
    /// `Inputs/ENT/*.shp` (the first, sorted), entrainment areas.
    pub entrainment: Option<PathBuf>,
    /// `Inputs/RES/*.shp`, resistance (forest) areas.
    pub resistance: Option<PathBuf>,
    /// `Inputs/DAM/*.shp`, dam lines.
    pub dam: Option<PathBuf>,
    /// `Inputs/SECREL/*.shp`, secondary release areas.
    pub secondary_release: Option<PathBuf>,
    /// `Inputs/LINES/path_aimec*.shp` (else the first line file), the thalweg.
    pub thalweg: Option<PathBuf>,
}

/// The shapefiles (`.shp`) and rasters of a folder, sorted by name; empty when it is missing.
fn files_with(dir: &Path, exts: &[&str]) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| exts.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    v.sort();
    v
}

impl AvaFrameInputs {
    /// Finds the inputs of the AvaFrame directory `dir`; errors name what is missing and where
    /// AvaFrame expects it.
    pub fn find(dir: &Path) -> Result<Self, FileError> {
        let inputs = dir.join("Inputs");
        if !inputs.is_dir() {
            return Err(FileError::invalid(
                dir,
                "is not an AvaFrame avalanche directory: it has no `Inputs/` folder (AvaFrame keeps the DEM in Inputs/ and the release areas in Inputs/REL/)",
            ));
        }
        let dems = files_with(&inputs, &["asc", "tif", "tiff"]);
        let dem = match dems.as_slice() {
            [d] => d.clone(),
            [] => {
                return Err(FileError::invalid(
                    &inputs,
                    "holds no DEM: put the DEM (.asc with its .prj, or GeoTIFF) directly in Inputs/, as AvaFrame does",
                ));
            }
            many => {
                let names: Vec<String> = many
                    .iter()
                    .map(|p| {
                        p.file_name()
                            .unwrap_or_default()
                            .to_string_lossy()
                            .into_owned()
                    })
                    .collect();
                return Err(FileError::invalid(
                    &inputs,
                    format!(
                        "holds {} rasters ({}); AvaFrame expects exactly one DEM there: move the others away",
                        many.len(),
                        names.join(", ")
                    ),
                ));
            }
        };
        let releases = files_with(&inputs.join("REL"), &["shp"]);
        if releases.is_empty() {
            return Err(FileError::invalid(
                &inputs,
                "has no release area: put the release polygons as shapefiles in Inputs/REL/",
            ));
        }
        let first = |sub: &str| files_with(&inputs.join(sub), &["shp"]).into_iter().next();
        let lines = files_with(&inputs.join("LINES"), &["shp"]);
        let thalweg = lines
            .iter()
            .find(|p| {
                p.file_stem()
                    .is_some_and(|s| s.to_string_lossy().starts_with("path_aimec"))
            })
            .or(lines.first())
            .cloned();
        Ok(Self {
            dir: dir.to_path_buf(),
            dem,
            releases,
            entrainment: first("ENT"),
            resistance: first("RES"),
            dam: first("DAM"),
            secondary_release: first("SECREL"),
            thalweg,
        })
    }
}

/// Whether the polygons at `path` carry a numeric `thickness` attribute on every feature
/// (AvaFrame's convention for release and entrainment thickness).
fn has_thickness(path: &Path) -> bool {
    io::read_polygons(path, Some("thickness"))
        .map(|l| !l.values.is_empty() && l.values.iter().all(|v| v.is_some()))
        .unwrap_or(false)
}

/// The scene text for one release file of `inp`, paths relative to `scene_dir`.
pub fn scene_text(inp: &AvaFrameInputs, release: &Path, scene_dir: &Path) -> String {
    let r = |p: &Path| io::relative_path(scene_dir, p);
    let stem = release
        .file_stem()
        .map_or("release".into(), |s| s.to_string_lossy().into_owned());
    let ava = inp
        .dir
        .file_name()
        .map_or("AvaFrame".into(), |s| s.to_string_lossy().into_owned());
    let mut t = format!(
        "# Imported from the AvaFrame avalanche directory {} by {}:\n#   granava import avaframe {} --out SCENE.toml\n# Release scenario: {}.\n",
        inp.dir.display(),
        granava_core::VERSION_LINE,
        inp.dir.display(),
        release.display()
    );
    t.push_str(&format!(
        "name = \"{ava} ({stem})\"\n\n[terrain]\ndem = \"{}\"\n\n",
        r(&inp.dem)
    ));
    t.push_str(&format!("[release]\nareas = \"{}\"\n", r(release)));
    if has_thickness(release) {
        t.push_str("thickness_attribute = \"thickness\"   # AvaFrame's slope-normal release thickness (m)\n\n");
    } else {
        t.push_str("thickness_m = 1.0   # AvaFrame's default relTh; the file has no `thickness` attribute\n\n");
    }
    if let Some(e) = &inp.entrainment {
        t.push_str(&format!("[erodible]\nareas = \"{}\"\n", r(e)));
        if has_thickness(e) {
            t.push_str(
                "depth_attribute = \"thickness\"   # AvaFrame's entrainment thickness (m)\n\n",
            );
        } else {
            t.push_str("depth_m = 0.3   # AvaFrame's default entTh; the file has no `thickness` attribute\n\n");
        }
    }
    t.push_str(
        "# AvaFrame's default friction model, samosATAuto, with its com1DFA values (com1DFACfg.ini;\n\
         # docs/MODEL.md, \"samosAT\"): the small, medium or standard calibration by the release\n\
         # volume (under 25 000, under 60 000, else standard). summary.json says which one ran.\n\
         [friction]\nlaw = \"samosat\"\nvariant = \"auto\"\n\
         mu = 0.155         # musamosat\ntau0_pa = 0.0      # tau0samosat (Pa)\n\
         rs0 = 0.222        # Rs0samosat\nkappa = 0.43       # kappasamosat\n\
         r_m = 0.05         # Rsamosat (m)\nb = 4.13           # Bsamosat\n\
         vol_class_small_m3 = 25000.0    # volClassSmall\n\
         vol_class_medium_m3 = 60000.0   # volClassMedium\n\n\
         [friction.small]   # samosATSmall\nmu = 0.22\ntau0_pa = 0.0\nrs0 = 0.222\nkappa = 0.43\nr_m = 0.05\nb = 4.13\n\n\
         [friction.medium]  # samosATMedium\nmu = 0.17\ntau0_pa = 0.0\nrs0 = 0.222\nkappa = 0.43\nr_m = 0.05\nb = 4.13\n\n",
    );
    t.push_str("[material]\ndensity_kg_m3 = 200.0   # AvaFrame's default rho\n\n");
    if let Some(p) = &inp.resistance {
        t.push_str(&format!(
            "# AvaFrame's resistance (forest) areas, with its com1DFA defaults.\n[[resistance]]\nareas = \"{}\"\nc_res = 0.01                 # AvaFrame's cResH\ndestroy_depth_m = 10.0       # AvaFrame's forestThMax\ndestroy_speed_m_s = 40.0     # AvaFrame's forestVMax\n\n",
            r(p)
        ));
    }
    if let Some(p) = &inp.dam {
        let has_slope = io::read_lines_z(p, &["slope"])
            .map(|l| {
                !l.values.is_empty()
                    && l.values
                        .iter()
                        .all(|v| v.first().is_some_and(|s| s.is_some()))
            })
            .unwrap_or(false);
        t.push_str(&format!(
            "# AvaFrame's dam: the crest from the line's z.\n[[dam]]\nlines = \"{}\"\n",
            r(p)
        ));
        if has_slope {
            t.push_str("slope_attribute = \"slope\"    # AvaFrame's wall inclination (°)\n\n");
        } else {
            t.push_str("slope_deg = 60.0   # the file has no `slope` attribute: set the wall inclination (°)\n\n");
        }
    }
    if let Some(p) = &inp.secondary_release {
        t.push_str(&format!(
            "# AvaFrame's secondary release areas: released when the flow reaches them.\n[secondary_release]\nareas = \"{}\"\n",
            r(p)
        ));
        if has_thickness(p) {
            t.push_str("thickness_attribute = \"thickness\"   # slope-normal (m)\n\n");
        } else {
            t.push_str("thickness_m = 1.0   # AvaFrame's default secRelTh; the file has no `thickness` attribute\n\n");
        }
    }
    t.push_str("\n[output]\n");
    if let Some(l) = &inp.thalweg {
        t.push_str(&format!(
            "thalweg = \"{}\"   # AvaFrame's AIMEC path\n",
            r(l)
        ));
    }
    t
}

/// One scene written by [`import_avaframe`].
#[derive(Clone, Debug, PartialEq)]
pub struct ImportedScene {
    pub path: PathBuf,
    pub release: PathBuf,
}

/// Writes one scene per release file of `dir`: `out` itself with one release file, else
/// `<out stem>_<release stem>.toml` beside it. An existing scene file is refused unless
/// `force`. Each is resolved (DEM, polygons and all) before it is reported, so an import that
/// returns Ok gives scenes `granava run` takes.
pub fn import_avaframe(
    dir: &Path,
    out: &Path,
    force: bool,
) -> Result<Vec<ImportedScene>, config::ConfigError> {
    let inp = AvaFrameInputs::find(dir)?;
    let scene_dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let out_stem = out
        .file_stem()
        .map_or("scene".into(), |s| s.to_string_lossy().into_owned());
    let mut written = Vec::new();
    for release in &inp.releases {
        let path = if inp.releases.len() == 1 {
            out.to_path_buf()
        } else {
            let stem = release.file_stem().unwrap_or_default().to_string_lossy();
            scene_dir.join(format!("{out_stem}_{stem}.toml"))
        };
        if !force && path.exists() {
            return Err(FileError::invalid(
                &path,
                "exists; choose another --out, or pass --force to replace it",
            )
            .into());
        }
        let text = scene_text(&inp, release, scene_dir);
        io::write_bytes_atomic(&path, text.as_bytes()).map_err(FileError::from)?;
        config::load_scene(&path, &[])?;
        written.push(ImportedScene {
            path,
            release: release.clone(),
        });
    }
    Ok(written)
}
