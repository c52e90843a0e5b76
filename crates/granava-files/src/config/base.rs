//! [`SceneBase`]: a scene read and resolved once, whose variants by overrides are built in
//! memory (calibration evaluations, ensemble members, the checks of their parameters).

use super::scene_file::{InputDigest, SceneFile, scene_file_from};
use super::{ConfigError, DottedKey};
use crate::io;
use granava_core::scene::Scene;
use std::path::{Path, PathBuf};

/// A scene read and resolved once, from which variants by overrides are made in memory:
/// calibrations and ensembles run hundreds of variants of one scene that differ only in their
/// physics, and read neither the scene file nor, where the overrides leave them, its inputs
/// again.
#[derive(Clone, Debug)]
pub struct SceneBase {
    /// The scene file.
    pub path: PathBuf,
    pub file: SceneFile,
    pub scene: Scene,
    /// The contents of the files the scene reads.
    pub inputs: Vec<InputDigest>,
    /// What [`SceneFile::resolve_with_warnings`] warned about.
    pub warnings: Vec<String>,
    /// The scene file's TOML as read, before any override: every variant starts from it.
    table: toml::Table,
}

/// The sections whose overrides change only the physics of a resolved scene (what
/// [`SceneBase::variant_scene`] takes from the overridden file onto the base's arrays).
const PHYSICS_SECTIONS: [&str; 6] = [
    "friction",
    "numerics",
    "material",
    "snow",
    "erosion",
    "deposition",
];
/// The sections whose overrides change the release, built again on the base's DEM.
const RELEASE_SECTIONS: [&str; 2] = ["release", "secondary_release"];

impl SceneBase {
    /// Reads and resolves the scene at `path` with no overrides.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = io::read_toml_text(path, "scene file")?;
        let table: toml::Table = io::parse_toml(path, &text)?;
        let file = scene_file_from(path, table.clone(), &[], Some(&text))?;
        let (scene, warnings) = file.resolve_with_warnings(path)?;
        Ok(Self {
            path: path.to_path_buf(),
            inputs: file.input_digests()?,
            file,
            scene,
            warnings,
            table,
        })
    }

    /// A base from a scene already resolved from `file`, the scene file at `path` (read
    /// here once more for its TOML, and its input files digested).
    pub fn new(
        path: &Path,
        file: SceneFile,
        scene: Scene,
        warnings: Vec<String>,
    ) -> Result<Self, ConfigError> {
        let text = io::read_toml_text(path, "scene file")?;
        let table: toml::Table = io::parse_toml(path, &text)?;
        Ok(Self {
            path: path.to_path_buf(),
            inputs: file.input_digests()?,
            file,
            scene,
            warnings,
            table,
        })
    }

    /// The scene with `overrides`, as `load_scene` would give it, built in memory: the scene
    /// file's TOML kept at load with the overrides set ([`SceneBase::variant_file`]), then
    /// resolved onto the base's arrays ([`SceneBase::variant_scene`]).
    pub fn variant(
        &self,
        overrides: &[(String, toml::Value)],
    ) -> Result<(SceneFile, Scene), ConfigError> {
        let sf = self.variant_file(overrides)?;
        let sc = self.variant_scene(&sf, overrides)?;
        Ok((sf, sc))
    }

    /// The number the scene file gives `key`, if it gives one (not a default it leaves out).
    pub fn number(&self, key: &DottedKey) -> Option<f64> {
        key.number(&self.table)
    }

    /// The scene file with `overrides`, as `read_scene_file` would read it, from the TOML kept
    /// at load (the file is not read again).
    pub fn variant_file(
        &self,
        overrides: &[(String, toml::Value)],
    ) -> Result<SceneFile, ConfigError> {
        scene_file_from(&self.path, self.table.clone(), overrides, None)
    }

    /// The scene of `sf`, this base's file with `overrides` ([`SceneBase::variant_file`]),
    /// decided by the sections the overrides name. When they name only physics sections
    /// (friction, numerics, material, snow, erosion, deposition), the base's arrays are
    /// reused and only those sections are taken from `sf`, after the same checks `resolve`
    /// makes. When they name the release sections too (a calibrated or sampled release
    /// thickness), the release is built again on the base's DEM (dams burnt in) and the DEM,
    /// its resampling, the erodible depth and the thalweg coordinates are reused. Any other
    /// section (terrain, erodible, output, resistance, dam) resolves the variant from its
    /// files.
    pub fn variant_scene(
        &self,
        sf: &SceneFile,
        overrides: &[(String, toml::Value)],
    ) -> Result<Scene, ConfigError> {
        let in_any = |k: &str, sections: &[&str]| {
            sections.contains(&k.split('.').next().unwrap_or_default().trim())
        };
        let ground_same = overrides
            .iter()
            .all(|(k, _)| in_any(k, &PHYSICS_SECTIONS) || in_any(k, &RELEASE_SECTIONS));
        let release_same = !overrides.iter().any(|(k, _)| in_any(k, &RELEASE_SECTIONS));
        if !ground_same {
            return sf.resolve(&self.path);
        }
        sf.check_physics(&self.path)?;
        let mut sc = self.scene.clone();
        if !release_same {
            let rel = sf.released(&self.path, &sc.dem)?;
            sc.release_depth = rel.depth;
            sc.release_outline = rel.outline;
            sc.secondary = rel.secondary;
            sc.inflow = rel.inflow;
        }
        sc.friction = sf.friction.clone();
        sc.numerics = sf.numerics.clone();
        sc.density_kg_m3 = sf.material.density_kg_m3;
        sc.snow = sf.snow.clone();
        sc.erosion = sf.erosion.clone();
        sc.deposition = sf.deposition.clone();
        sc.resolve_friction();
        Ok(sc)
    }
}
