//! Issue #15, "no silent wrong results": one test (or more) per defect the issue lists, each
//! failing on the code before it. Output folders owned by their command (stale files removed,
//! a manifest written last), content hashes of input files, bounded resources, and messages
//! that name the input at fault.

use crate::common;

use common::{granava, root};
use std::path::{Path, PathBuf};
use std::process::Output;

fn run_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = granava();
    c.arg("--quiet").args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let o = run_env(args, &[]);
    assert!(
        o.status.success(),
        "granava {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr)
}

fn fails_env(args: &[&str], env: &[(&str, &str)]) -> String {
    let o = run_env(args, env);
    assert!(
        !o.status.success(),
        "granava {args:?} should have failed:\n{}",
        String::from_utf8_lossy(&o.stdout)
    );
    // An error, not an abort or a panic.
    assert_eq!(o.status.code(), Some(1), "{o:?}");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!err.contains("panicked"), "{err}");
    err
}

fn fails(args: &[&str]) -> String {
    fails_env(args, &[])
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The plain files of a folder, by name.
fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| e.file_type().unwrap().is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// The names a marker (summary.json, manifest.json) lists, checking each size and BLAKE3.
fn listed(dir: &Path, marker: &str) -> Vec<String> {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join(marker)).unwrap()).unwrap();
    let mut names = Vec::new();
    for f in v["files"].as_array().unwrap() {
        let name = f["name"].as_str().unwrap().to_string();
        let bytes = std::fs::read(dir.join(&name)).unwrap();
        assert_eq!(f["bytes"].as_u64().unwrap(), bytes.len() as u64, "{name}");
        assert_eq!(
            f["blake3"].as_str().unwrap(),
            blake3::hash(&bytes).to_hex().as_str(),
            "{name}"
        );
        names.push(name);
    }
    names.sort();
    names
}

/// Checks that the marker lists exactly the other files of the folder but `except`.
fn marker_lists_everything(dir: &Path, marker: &str, except: &[&str]) {
    let mut want = files(dir);
    want.retain(|n| n != marker && !except.contains(&n.as_str()));
    assert_eq!(listed(dir, marker), want, "{}", dir.display());
}

fn plane() -> PathBuf {
    root().join("configs/inclined-plane.toml")
}

// ---- 1. Stale results in a reused --out -------------------------------------------------

#[test]
fn a_rerun_removes_the_earlier_runs_snapshots_and_rasters_of_another_format() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("run");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "the user's").unwrap();
    ok(&[
        "run",
        s(&plane()),
        "--out",
        s(&out),
        "--set",
        "output.snapshots=[2.0]",
    ]);
    assert!(files(&out).iter().any(|f| f.starts_with("snapshot_t")));
    marker_lists_everything(&out, "summary.json", &["notes.txt"]);
    ok(&["run", s(&plane()), "--out", s(&out), "--format", "ascii"]);
    let now = files(&out);
    assert!(
        !now.iter()
            .any(|f| f.ends_with(".tif") || f.starts_with("snapshot_t")),
        "{now:?}"
    );
    assert!(now.contains(&"peak_depth_m.asc".to_string()));
    // The user's file is neither removed nor listed.
    assert!(now.contains(&"notes.txt".to_string()));
    marker_lists_everything(&out, "summary.json", &["notes.txt"]);
}

#[test]
fn a_folder_with_files_of_a_runs_names_but_no_run_is_refused_without_force() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("mine");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("map.png"), "the user's own map").unwrap();
    let e = fails(&["run", s(&plane()), "--out", s(&out)]);
    assert!(e.contains("map.png") && e.contains("--force"), "{e}");
    assert_eq!(
        std::fs::read_to_string(out.join("map.png")).unwrap(),
        "the user's own map"
    );
    ok(&["run", s(&plane()), "--out", s(&out), "--force"]);
    assert!(out.join("summary.json").is_file());
    // Another command's folder is refused too.
    let e = fails(&[
        "hazard",
        s(&root().join("configs/hazard-test.toml")),
        "--out",
        s(&out),
    ]);
    assert!(e.contains("granava run"), "{e}");
}

/// The hazard-test ensemble with other thresholds, its scene given absolutely.
fn ensemble_with(dir: &Path, name: &str, thresholds: &str) -> PathBuf {
    let text = std::fs::read_to_string(root().join("configs/hazard-test.toml"))
        .unwrap()
        .replace(
            "scene = \"inclined-plane.toml\"",
            &format!("scene = {:?}", s(&plane())),
        )
        .replace("values = [1.0, 3.0, 30.0]", thresholds);
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_hazard_rerun_or_a_killed_one_leaves_no_map_of_the_earlier_ensemble() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("hz");
    let first = ensemble_with(t.path(), "a.toml", "values = [1.0, 3.0, 30.0]");
    let second = ensemble_with(t.path(), "b.toml", "values = [2.0]");
    ok(&["hazard", s(&first), "--out", s(&out)]);
    assert!(out.join("prob_peak_pressure_kpa_gt_30.tif").is_file());
    marker_lists_everything(&out, "manifest.json", &[]);
    // A killed rerun: the earlier report and maps are gone, only the checkpoint is there.
    let o = run_env(
        &["hazard", s(&second), "--out", s(&out)],
        &[("GRANAVA_HAZARD_STOP_AFTER", "5")],
    );
    assert!(!o.status.success());
    assert_eq!(files(&out), vec!["checkpoint.gvpart".to_string()]);
    ok(&["hazard", s(&second), "--out", s(&out), "--resume"]);
    let now = files(&out);
    assert!(
        !now.iter()
            .any(|f| f.contains("_gt_30") || f.contains("_gt_3.")),
        "{now:?}"
    );
    assert!(now.contains(&"prob_peak_pressure_kpa_gt_2.tif".to_string()));
    marker_lists_everything(&out, "manifest.json", &[]);
}

// ---- 2. Content hashes of the input files -------------------------------------------------

/// A 60 × 20 ESRI ASCII grid of a 30° plane (5 m cells), `bump` m added at one cell.
fn write_dem(p: &Path, bump: f64) {
    let (nc, nr, cell) = (60, 20, 5.0);
    let mut t = format!(
        "ncols {nc}\nnrows {nr}\nxllcorner 0\nyllcorner 0\ncellsize {cell}\nNODATA_value -9999\n"
    );
    for r in 0..nr {
        for c in 0..nc {
            let z = 200.0 - (c as f64 + 0.5) * cell * 30f64.to_radians().tan();
            let z = if (r, c) == (10, 50) { z + bump } else { z };
            t += &format!("{z:.3} ");
        }
        t += "\n";
    }
    std::fs::write(p, t).unwrap();
}

/// A scene on `dem.asc` in `dir`, and a 4-member ensemble of it.
fn dem_ensemble(dir: &Path) -> PathBuf {
    write_dem(&dir.join("dem.asc"), 0.0);
    std::fs::write(
        dir.join("scene.toml"),
        "[terrain]\ndem = \"dem.asc\"\n[release]\npolygon = [[20.0, 30.0], [60.0, 30.0], [60.0, 70.0], [20.0, 70.0]]\nthickness_m = 1.5\n[friction]\nlaw = \"voellmy\"\nmu = 0.3\nxi = 1000.0\n[numerics]\nt_end_s = 20.0\n",
    )
    .unwrap();
    let e = dir.join("ens.toml");
    std::fs::write(
        &e,
        "scene = \"scene.toml\"\nmembers = 4\nseed = 3\n[[input]]\nname = \"friction.mu\"\ndist = { dist = \"uniform\", min = 0.25, max = 0.35 }\n[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [0.01]\n[output]\ncheckpoint_every = 1\n",
    )
    .unwrap();
    e
}

#[test]
fn merge_refuses_shards_run_on_different_contents_of_the_dem_naming_it() {
    let t = tempfile::tempdir().unwrap();
    let ens = dem_ensemble(t.path());
    let parts = t.path().join("parts");
    ok(&["hazard", s(&ens), "--shard", "1/2", "--out", s(&parts)]);
    // The same grid, one cell 0.5 m higher.
    write_dem(&t.path().join("dem.asc"), 0.5);
    ok(&["hazard", s(&ens), "--shard", "2/2", "--out", s(&parts)]);
    let e = fails(&[
        "merge",
        s(&parts.join("part-0001-of-0002.gvpart")),
        s(&parts.join("part-0002-of-0002.gvpart")),
        "--out",
        s(&t.path().join("merged")),
    ]);
    assert!(e.contains("dem.asc") && e.contains("terrain.dem"), "{e}");
    // The resolved ensemble records the digest of every input.
    ok(&["hazard", s(&ens), "--out", s(&t.path().join("whole"))]);
    let resolved = std::fs::read_to_string(t.path().join("whole/ensemble.resolved.toml")).unwrap();
    assert!(
        resolved.contains("# input terrain.dem blake3 "),
        "{resolved}"
    );
}

#[test]
fn resume_refuses_a_checkpoint_made_on_other_contents_of_the_dem_naming_it() {
    let t = tempfile::tempdir().unwrap();
    let ens = dem_ensemble(t.path());
    let out = t.path().join("hz");
    let o = run_env(
        &["hazard", s(&ens), "--out", s(&out)],
        &[("GRANAVA_HAZARD_STOP_AFTER", "2")],
    );
    assert!(!o.status.success());
    assert!(out.join("checkpoint.gvpart").is_file());
    write_dem(&t.path().join("dem.asc"), 0.5);
    let e = fails(&["hazard", s(&ens), "--out", s(&out), "--resume"]);
    assert!(e.contains("dem.asc") && e.contains("have changed"), "{e}");
    // The refused resume kept the checkpoint.
    assert!(out.join("checkpoint.gvpart").is_file());
}

#[test]
fn resume_without_a_checkpoint_says_so() {
    let t = tempfile::tempdir().unwrap();
    let ens = dem_ensemble(t.path());
    let out = t.path().join("hz");
    let msg = ok(&["hazard", s(&ens), "--out", s(&out), "--resume"]);
    assert!(msg.contains("no checkpoint checkpoint.gvpart"), "{msg}");
}

#[test]
fn the_resolved_scene_of_a_run_holds_the_digest_of_its_dem() {
    let t = tempfile::tempdir().unwrap();
    dem_ensemble(t.path());
    let out = t.path().join("run");
    ok(&["run", s(&t.path().join("scene.toml")), "--out", s(&out)]);
    let text = std::fs::read_to_string(out.join("scene.resolved.toml")).unwrap();
    let dem = std::fs::read(t.path().join("dem.asc")).unwrap();
    let want = format!(
        "# input terrain.dem blake3 {} ",
        blake3::hash(&dem).to_hex()
    );
    assert!(text.contains(&want), "{text}");
}

// ---- 3. Unbounded requests ----------------------------------------------------------------

/// A little-endian TIFF of `w × h` f32 pixels, one strip, that holds no pixel data at all.
fn huge_tiff(w: u32, h: u32) -> Vec<u8> {
    let mut b: Vec<u8> = b"II*\0".to_vec();
    b.extend_from_slice(&8u32.to_le_bytes());
    let entries: [(u16, u16, u32, u32); 9] = [
        (256, 4, 1, w),         // ImageWidth
        (257, 4, 1, h),         // ImageLength
        (258, 3, 1, 32),        // BitsPerSample
        (259, 3, 1, 1),         // Compression: none
        (262, 3, 1, 1),         // Photometric: black is zero
        (273, 4, 1, 200),       // StripOffsets
        (278, 4, 1, h),         // RowsPerStrip
        (279, 4, 1, w * 4 * h), // StripByteCounts (wraps; the decoder checks it)
        (339, 3, 1, 3),         // SampleFormat: float
    ];
    b.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for (tag, typ, n, v) in entries {
        b.extend_from_slice(&tag.to_le_bytes());
        b.extend_from_slice(&typ.to_le_bytes());
        b.extend_from_slice(&n.to_le_bytes());
        if typ == 3 {
            b.extend_from_slice(&(v as u16).to_le_bytes());
            b.extend_from_slice(&[0, 0]);
        } else {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b.extend_from_slice(&0u32.to_le_bytes());
    b.resize(256, 0);
    b
}

fn scene_on(dir: &Path, dem: &str, release: &str) -> PathBuf {
    let p = dir.join("scene.toml");
    std::fs::write(
        &p,
        format!(
            "[terrain]\ndem = {dem:?}\n[release]\n{release}\n[friction]\nlaw = \"voellmy\"\nmu = 0.3\nxi = 1000.0\n"
        ),
    )
    .unwrap();
    p
}

const REL: &str =
    "polygon = [[20.0, 30.0], [60.0, 30.0], [60.0, 70.0], [20.0, 70.0]]\nthickness_m = 1.5";

#[test]
fn a_tiny_geotiff_declaring_60000_squared_pixels_is_refused_with_an_estimate() {
    let t = tempfile::tempdir().unwrap();
    std::fs::write(t.path().join("dem.tif"), huge_tiff(60000, 60000)).unwrap();
    let scene = scene_on(t.path(), "dem.tif", REL);
    let e = fails_env(
        &["run", s(&scene), "--out", s(&t.path().join("o"))],
        &[("GRANAVA_MEMORY_MIB", "4096")],
    );
    assert!(
        e.contains("dem.tif") && e.contains("60000 × 60000 pixels") && e.contains("needs about"),
        "{e}"
    );
}

#[test]
fn a_millimetre_synthetic_cell_is_refused_naming_the_key() {
    let t = tempfile::tempdir().unwrap();
    let e = fails(&[
        "run",
        s(&plane()),
        "--out",
        s(&t.path().join("o")),
        "--set",
        "terrain.synthetic.cell_m=0.001",
    ]);
    assert!(
        e.contains("terrain.synthetic.cell_m") && e.contains("needs about"),
        "{e}"
    );
}

#[test]
fn a_billion_members_are_refused_before_allocating_them() {
    let t = tempfile::tempdir().unwrap();
    let e = fails_env(
        &[
            "hazard",
            s(&root().join("configs/hazard-test.toml")),
            "--members",
            "1000000000",
            "--out",
            s(&t.path().join("o")),
        ],
        &[("GRANAVA_MEMORY_MIB", "8192")],
    );
    assert!(
        e.contains("1000000000 members") && e.contains("--members"),
        "{e}"
    );
}

#[test]
fn calibrations_of_a_billion_design_points_or_a_trillion_steps_are_refused() {
    let e = common::load_calib_err(
        "[[parameter]]\nname = \"friction.phi_prime\"\nmin = 0.02\nmax = 0.1\n[bayes]\ndesign = 1000000000\n",
    );
    assert!(
        e.contains("bayes.design") && e.contains("needs about"),
        "{e}"
    );
    let e = common::load_calib_err(
        "[[parameter]]\nname = \"friction.phi_prime\"\nmin = 0.02\nmax = 0.1\n[bayes]\nsteps = 1000000000000\n",
    );
    assert!(
        e.contains("bayes.steps") && e.contains("needs about"),
        "{e}"
    );
}

// ---- 4. Runs for years, thread pools that hang ------------------------------------------

#[test]
fn a_run_to_a_far_t_end_ends_at_max_steps_with_its_own_stop_reason() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("o");
    let msg = ok(&[
        "run",
        s(&plane()),
        "--out",
        s(&out),
        "--set",
        "numerics.stop=\"t_end\"",
        "--set",
        "numerics.t_end_s=1e12",
        "--set",
        "numerics.max_steps=40",
    ]);
    assert!(msg.contains("numerics.max_steps"), "{msg}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(v["stop_reason"], "max_steps");
    assert_eq!(v["steps"], 40);
}

#[test]
fn a_hundred_thousand_threads_are_refused() {
    let t = tempfile::tempdir().unwrap();
    let e = fails(&[
        "--threads",
        "100000",
        "run",
        s(&plane()),
        "--out",
        s(&t.path().join("o")),
    ]);
    assert!(
        e.contains("--threads 100000") && e.contains("per core"),
        "{e}"
    );
}

// ---- 5. Messages that name the input at fault --------------------------------------------

#[test]
fn a_dem_value_of_1e308_is_refused_at_its_row_and_column() {
    let t = tempfile::tempdir().unwrap();
    let p = t.path().join("dem.asc");
    write_dem(&p, 0.0);
    let text = std::fs::read_to_string(&p).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    // Row 4 of the file (counting from 1 at the top), column 7.
    let mut vals: Vec<String> = lines[6 + 3]
        .split_whitespace()
        .map(str::to_string)
        .collect();
    vals[6] = "1e308".into();
    lines[6 + 3] = vals.join(" ");
    std::fs::write(&p, lines.join("\n")).unwrap();
    let scene = scene_on(t.path(), "dem.asc", REL);
    let e = fails(&["run", s(&scene), "--out", s(&t.path().join("o"))]);
    assert!(
        e.contains("dem.asc") && e.contains("row 4, column 7") && e.contains("not physical"),
        "{e}"
    );
    assert!(!e.contains("diverged"), "{e}");
}

#[test]
fn a_thickness_of_1e300_is_refused_as_a_thickness() {
    let t = tempfile::tempdir().unwrap();
    write_dem(&t.path().join("dem.asc"), 0.0);
    let rel = REL.replace("1.5", "1e300");
    let scene = scene_on(t.path(), "dem.asc", &rel);
    let e = fails(&["run", s(&scene), "--out", s(&t.path().join("o"))]);
    assert!(e.contains("release thickness") && e.contains("100"), "{e}");
    assert!(!e.contains("diverged"), "{e}");
}

#[test]
fn truncated_shapefiles_and_geotiffs_say_truncated() {
    let t = tempfile::tempdir().unwrap();
    for ext in ["shp", "shx", "dbf", "prj"] {
        std::fs::copy(
            root().join(format!("data/avaKot/REL/relKot.{ext}")),
            t.path().join(format!("rel.{ext}")),
        )
        .unwrap();
    }
    let shp = t.path().join("rel.shp");
    let bytes = std::fs::read(&shp).unwrap();
    std::fs::write(&shp, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let e = granava::io::read_polygons(&shp, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("truncated"), "{e}");

    let tif = t.path().join("dem.tif");
    let dem = granava::io::read_dem(&root().join("data/avaKot/avaKot.asc")).unwrap();
    granava::io::write_raster(&tif, &dem, granava::io::RasterFormat::GeoTiff).unwrap();
    let bytes = std::fs::read(&tif).unwrap();
    std::fs::write(&tif, &bytes[..bytes.len() / 2]).unwrap();
    let e = granava::io::read_dem(&tif).unwrap_err().to_string();
    assert!(e.contains("truncated"), "{e}");
}

#[test]
fn a_duplicated_posterior_column_is_named_as_such() {
    let t = tempfile::tempdir().unwrap();
    let csv = t.path().join("posterior.csv");
    std::fs::write(
        &csv,
        "draw,chain,friction.mu,friction.mu,log_posterior\n0,0,0.3,0.3,-1\n1,0,0.31,0.31,-1\n",
    )
    .unwrap();
    let ens = t.path().join("e.toml");
    std::fs::write(
        &ens,
        format!(
            "scene = {:?}\nmembers = 4\nseed = 1\n[posterior]\ncsv = \"posterior.csv\"\n[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [0.01]\n",
            s(&plane())
        ),
    )
    .unwrap();
    let e = granava::hazard::Ensemble::load(&ens, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("appears twice"), "{e}");
    assert!(!e.contains("[[input]]"), "{e}");
}

#[test]
fn a_release_between_the_centres_of_coarse_cells_says_so() {
    let t = tempfile::tempdir().unwrap();
    let e = fails(&[
        "run",
        s(&plane()),
        "--out",
        s(&t.path().join("o")),
        "--set",
        "terrain.synthetic.cell_m=50.0",
        // 15 m square between the 50 m cells' centres (x 25, 75; y −25, 25).
        "--set",
        "release.polygon=[[55.0, 5.0], [70.0, 5.0], [70.0, 20.0], [55.0, 20.0]]",
    ]);
    assert!(
        e.contains("covers no cell") && e.contains("no cell centre of its 50 m cells"),
        "{e}"
    );
}

// ---- 6. Minor: warnings, part counts ------------------------------------------------------

#[test]
fn a_bow_tie_release_and_a_zero_thickness_are_warned_about() {
    let t = tempfile::tempdir().unwrap();
    write_dem(&t.path().join("dem.asc"), 0.0);
    let bow =
        "polygon = [[20.0, 30.0], [80.0, 70.0], [80.0, 30.0], [20.0, 50.0]]\nthickness_m = 1.5";
    let scene = scene_on(t.path(), "dem.asc", bow);
    let out = t.path().join("o");
    let msg = ok(&[
        "run",
        s(&scene),
        "--out",
        s(&out),
        "--set",
        "numerics.t_end_s=5.0",
    ]);
    assert!(
        msg.contains("warning:") && msg.contains("crosses itself"),
        "{msg}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(
        v["warnings"][0]
            .as_str()
            .unwrap()
            .contains("crosses itself")
    );
    let sf = granava::config::read_scene_file(
        &scene,
        &[("release.thickness_m".into(), toml::Value::Float(0.0))],
    )
    .unwrap();
    let (_, w) = sf.resolve_with_warnings(&scene).unwrap();
    assert!(w.iter().any(|w| w.contains("thickness 0 m")), "{w:?}");
}

// ---- Issue #38, round two -----------------------------------------------------------------

/// Waits (up to a minute) for `path` to exist; false when it never did.
fn wait_for(path: &Path) -> bool {
    for _ in 0..600 {
        if path.exists() {
            return true;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    false
}

/// The hazard-test ensemble with `members` members, its scene given absolutely: a few
/// seconds of members at 400, long enough for a second command to meet the first.
fn long_ensemble(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(root().join("configs/hazard-test.toml"))
        .unwrap()
        .replace(
            "scene = \"inclined-plane.toml\"",
            &format!("scene = {:?}", s(&plane())),
        );
    let p = dir.join("long.toml");
    std::fs::write(&p, text).unwrap();
    p
}

// 3. A user's files in --out are lost.

#[test]
fn an_input_in_out_under_an_outputs_name_is_refused_even_with_force() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("run");
    std::fs::create_dir_all(&out).unwrap();
    // The DEM lies in --out under the name of the run's deposit raster.
    write_dem(&out.join("deposit_depth_m.asc"), 0.0);
    let before = std::fs::read(out.join("deposit_depth_m.asc")).unwrap();
    let scene = t.path().join("scene.toml");
    std::fs::write(
        &scene,
        "[terrain]\ndem = \"run/deposit_depth_m.asc\"\n[release]\npolygon = [[20.0, 30.0], [60.0, 30.0], [60.0, 70.0], [20.0, 70.0]]\nthickness_m = 1.5\n[friction]\nlaw = \"voellmy\"\nmu = 0.3\nxi = 1000.0\n[numerics]\nt_end_s = 20.0\n",
    )
    .unwrap();
    for force in [false, true] {
        let mut args = vec!["run", s(&scene), "--out", s(&out), "--format", "ascii"];
        if force {
            args.push("--force");
        }
        let e = fails(&args);
        assert!(
            e.contains("deposit_depth_m.asc") && e.contains("an input of this command"),
            "{e}"
        );
        assert_eq!(
            std::fs::read(out.join("deposit_depth_m.asc")).unwrap(),
            before
        );
    }
}

#[test]
fn reruns_keep_files_that_only_start_like_an_output() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("run");
    ok(&["run", s(&plane()), "--out", s(&out)]);
    let mine = [
        "peak_depth_m.tif.orig",
        "peak_depth_m.txt",
        "snapshot_taken.jpg",
    ];
    for m in mine {
        std::fs::write(out.join(m), "the user's").unwrap();
    }
    ok(&["run", s(&plane()), "--out", s(&out)]);
    for m in mine {
        assert!(out.join(m).is_file(), "{m} was removed");
    }
    marker_lists_everything(&out, "summary.json", &mine);
    let hz = t.path().join("hz");
    let ens = ensemble_with(t.path(), "a.toml", "values = [1.0]");
    ok(&["hazard", s(&ens), "--out", s(&hz)]);
    std::fs::write(hz.join("prob_mine.txt"), "the user's").unwrap();
    ok(&["hazard", s(&ens), "--out", s(&hz)]);
    assert!(hz.join("prob_mine.txt").is_file());
}

/// An input under a name the command never writes is refused as well: the folder would
/// mix results with what they were made from, and `--out .` beside the scene is a slip.
#[test]
fn a_folder_holding_an_input_is_refused_as_out() {
    let t = tempfile::tempdir().unwrap();
    let scene = t.path().join("my scene.toml");
    std::fs::copy(plane(), &scene).unwrap();
    let before = files(t.path());
    for force in [false, true] {
        let mut args = vec!["run", s(&scene), "--out", s(t.path())];
        if force {
            args.push("--force");
        }
        let e = fails(&args);
        assert!(
            e.contains("my scene.toml")
                && e.contains("an input of this command")
                && e.contains("run-results"),
            "{e}"
        );
        assert_eq!(files(t.path()), before);
    }
    ok(&["run", s(&scene), "--out", s(&t.path().join("run-results"))]);
}

#[test]
fn hazard_with_force_into_its_posteriors_folder_keeps_the_posterior() {
    let t = tempfile::tempdir().unwrap();
    let post = t.path().join("post");
    std::fs::create_dir_all(&post).unwrap();
    // A calibration's folder: its resolved file and the posterior it wrote.
    std::fs::write(post.join("calibration.resolved.toml"), "# a calibration\n").unwrap();
    let csv = post.join("posterior.csv");
    let mut text = String::from("draw,chain,friction.mu,log_posterior\n");
    for k in 0..6 {
        text += &format!("{k},{},{},-1.5\n", k % 2, 0.2 + 0.01 * k as f64);
    }
    std::fs::write(&csv, &text).unwrap();
    let ens = t.path().join("ens.toml");
    std::fs::write(
        &ens,
        format!(
            "scene = {:?}\nmembers = 4\nseed = 5\n[posterior]\ncsv = {:?}\n[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [0.01]\n",
            s(&plane()),
            s(&csv)
        ),
    )
    .unwrap();
    let e = fails(&["hazard", s(&ens), "--out", s(&post), "--force"]);
    assert!(
        e.contains("posterior.csv") && e.contains("an input of this command"),
        "{e}"
    );
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), text);
}

#[test]
fn the_home_folder_and_the_root_are_refused_as_out() {
    let t = tempfile::tempdir().unwrap();
    let home = t.path().join("home");
    std::fs::create_dir_all(&home).unwrap();
    let o = run_env(
        &["run", s(&plane()), "--out", s(&home), "--force"],
        &[("HOME", s(&home))],
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("your home folder"), "{e}");
    assert!(files(&home).is_empty(), "{:?}", files(&home));
    let e = fails(&["run", s(&plane()), "--out", "/", "--force"]);
    assert!(e.contains("root of the file system"), "{e}");
    assert!(!Path::new("/summary.json").exists());
}

// 6. Two commands into one --out.

#[test]
fn a_second_command_into_a_running_ones_folder_is_refused_and_the_manifest_lists_only_its_own() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("hz");
    let ens = long_ensemble(t.path());
    let first = granava()
        .args([
            "--quiet",
            "hazard",
            s(&ens),
            "--members",
            "400",
            "--out",
            s(&out),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let locked = wait_for(&out.join(".granava.lock"));
    // Written by someone else while the first runs, under a name of the form hazard writes.
    std::fs::write(out.join("prob_peak_depth_m_gt_7.tif"), "not the command's").unwrap();
    let second = run_env(&["hazard", s(&ens), "--out", s(&out), "--force"], &[]);
    let run = run_env(&["run", s(&plane()), "--out", s(&out), "--force"], &[]);
    let done = first.wait_with_output().unwrap();
    assert!(locked, "no lock file while the first command ran");
    for o in [&second, &run] {
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && e.contains("is in use") && e.contains("granava hazard"),
            "{e}"
        );
    }
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    let names = listed(&out, "manifest.json");
    assert!(names.contains(&"report.md".to_string()), "{names:?}");
    assert!(
        !names.contains(&"prob_peak_depth_m_gt_7.tif".to_string()),
        "{names:?}"
    );
    assert!(!out.join(".granava.lock").exists());
}

// 12. Interruption.

#[test]
fn a_kill_between_the_manifest_and_the_checkpoints_removal_leaves_one_or_the_other() {
    let t = tempfile::tempdir().unwrap();
    let ens = dem_ensemble(t.path());
    let out = t.path().join("hz");
    // Killed after the maps, before the manifest: the checkpoint says it is unfinished.
    let o = run_env(
        &["hazard", s(&ens), "--out", s(&out)],
        &[("GRANAVA_ABORT_AT", "maps")],
    );
    assert!(!o.status.success());
    assert!(out.join("checkpoint.gvpart").is_file(), "{:?}", files(&out));
    assert!(!out.join("manifest.json").exists());
    // Killed after the manifest, before the checkpoint's removal: both, either rerun right.
    let o = run_env(
        &["hazard", s(&ens), "--out", s(&out), "--resume"],
        &[("GRANAVA_ABORT_AT", "manifest")],
    );
    assert!(!o.status.success());
    assert!(out.join("checkpoint.gvpart").is_file() && out.join("manifest.json").is_file());
    // The killed process's lock is stale: the resume takes the folder over and finishes.
    assert!(out.join(".granava.lock").is_file());
    ok(&["hazard", s(&ens), "--out", s(&out), "--resume"]);
    assert!(!out.join("checkpoint.gvpart").exists());
    marker_lists_everything(&out, "manifest.json", &[]);
}

#[test]
fn a_rerun_without_resume_over_a_checkpoint_is_refused_unless_forced() {
    let t = tempfile::tempdir().unwrap();
    let ens = dem_ensemble(t.path());
    let out = t.path().join("hz");
    let o = run_env(
        &["hazard", s(&ens), "--out", s(&out)],
        &[("GRANAVA_HAZARD_STOP_AFTER", "2")],
    );
    assert!(!o.status.success());
    let e = fails(&["hazard", s(&ens), "--out", s(&out)]);
    assert!(
        e.contains("checkpoint.gvpart")
            && e.contains("2 of 4 members done")
            && e.contains("--resume")
            && e.contains("--force"),
        "{e}"
    );
    assert!(out.join("checkpoint.gvpart").is_file());
    let msg = ok(&["hazard", s(&ens), "--out", s(&out), "--force"]);
    assert!(msg.contains("discarding the checkpoint"), "{msg}");
}

#[test]
fn a_resume_with_another_member_count_names_it() {
    let t = tempfile::tempdir().unwrap();
    let ens = dem_ensemble(t.path());
    let out = t.path().join("hz");
    let o = run_env(
        &["hazard", s(&ens), "--out", s(&out)],
        &[("GRANAVA_HAZARD_STOP_AFTER", "2")],
    );
    assert!(!o.status.success());
    let e = fails(&[
        "hazard",
        s(&ens),
        "--out",
        s(&out),
        "--resume",
        "--members",
        "3",
    ]);
    assert!(e.contains("`members` is 4 there, 3 now"), "{e}");
}
