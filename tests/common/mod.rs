//! Helpers shared by the integration tests (`mod common;` in each test file).
// Each test crate uses a different subset of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository root (configs/, data/, observations/ are under it).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The synthetic twin of the Gongen-dake analog (`observations/gongen-dry-twin`).
pub fn twin_site() -> PathBuf {
    root().join("observations/gongen-dry-twin/site.toml")
}

/// Writes a calibration file `calib.toml` into `dir` against the twin site, given absolutely.
pub fn calib(dir: &Path, body: &str) -> PathBuf {
    let p = dir.join("calib.toml");
    let text = format!("site = {:?}\n{body}", twin_site().to_string_lossy());
    std::fs::write(&p, text).unwrap();
    p
}

/// The message of the error that loading the calibration `body` (against the twin) gives.
pub fn load_calib_err(body: &str) -> String {
    let d = tempfile::tempdir().unwrap();
    let p = calib(d.path(), body);
    match granava::calibrate::Calibration::load(&p) {
        Ok(_) => panic!("expected an error for:\n{body}"),
        Err(e) => e.to_string(),
    }
}

/// The `granava` binary built for these tests.
pub fn granava() -> Command {
    Command::new(env!("CARGO_BIN_EXE_granava"))
}

/// A CSV file as its header and its rows of strings.
pub fn read_csv(p: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(p).unwrap();
    let h = r.headers().unwrap().iter().map(String::from).collect();
    let rows = r
        .records()
        .map(|x| x.unwrap().iter().map(String::from).collect())
        .collect();
    (h, rows)
}

/// A small Voellmy scene on the synthetic 35° plane (5 m cells, a 30 m × 30 m release 1.5 m
/// slope-normal): a run takes a fraction of a second. Tests append their own tables.
pub const PLANE_SCENE: &str = r#"
[terrain.synthetic]
kind = "inclined_plane"
slope_deg = 35.0
length_m = 150.0
runout_m = 150.0
width_m = 60.0
cell_m = 5.0
transition_radius_m = 50.0

[release]
polygon = [[10.0, -15.0], [40.0, -15.0], [40.0, 15.0], [10.0, 15.0]]
thickness_m = 1.5

[friction]
law = "voellmy"
mu = 0.3
xi = 800.0
"#;
