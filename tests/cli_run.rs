//! The `granava run` command end to end on a small synthetic scene: the files a user gets, the
//! resolved scene that repeats the run, and errors that exit non-zero with a message.

use crate::common;

use common::granava;
use std::path::Path;

/// The shared plane with a name and two snapshots.
fn scene_text() -> String {
    format!(
        "name = \"cli test plane\"\n{}\n[output]\nsnapshots = [2.0, 4.0]\n",
        common::PLANE_SCENE
    )
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn run_writes_every_output_and_the_resolved_scene_repeats_it() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("plane.toml");
    std::fs::write(&scene, scene_text()).unwrap();
    let out = d.path().join("out");
    let st = granava()
        .args(["-q", "run"])
        .arg(&scene)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    for f in [
        "peak_depth_m.tif",
        "peak_speed_m_s.tif",
        "peak_pressure_kpa.tif",
        "deposit_depth_m.tif",
        "arrival_time_s.tif",
        "snapshot_t00002.0s_depth_m.tif",
        "snapshot_t00004.0s_speed_m_s.tif",
        "timeseries.csv",
        "summary.json",
        "scene.resolved.toml",
        "map.png",
        "timeseries.png",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let s = summary(&out);
    for k in [
        "steps",
        "simulated_time_s",
        "wall_time_s",
        "max_speed_m_s",
        "max_depth_m",
        "final_volume_m3",
        "inflow_volume_m3",
        "eroded_volume_m3",
        "mass_balance_rel_error",
        "stop_reason",
        "runout_m",
        "affected_area_m2",
    ] {
        assert!(s.get(k).is_some(), "summary.json lacks {k}");
    }
    assert!(s["mass_balance_rel_error"].as_f64().unwrap() < 1e-12);
    let released = s["released_volume_m3"].as_f64().unwrap();
    // 30 m × 30 m at 1.5 m slope-normal on 35°: volume per horizontal area 1.5/cos 35°.
    let expect = 6.0 * 6.0 * 25.0 * 1.5 / 35f64.to_radians().cos();
    assert!(
        (released - expect).abs() < 1e-9 * expect,
        "{released} vs {expect}"
    );

    // The time series has a header and one row per second, starting at 0.
    let ts = std::fs::read_to_string(out.join("timeseries.csv")).unwrap();
    let mut lines = ts.lines();
    assert!(lines.next().unwrap().starts_with(
        "t_s,flowing_volume_m3,deposited_volume_m3,eroded_volume_m3,inflow_volume_m3"
    ));
    assert!(lines.next().unwrap().starts_with("0.0,"));

    // The resolved scene carries the version and repeats the run exactly.
    let resolved = out.join("scene.resolved.toml");
    let text = std::fs::read_to_string(&resolved).unwrap();
    assert!(text.starts_with("# granava "));
    assert!(text.contains("h_min_m"), "defaults are not written out");
    let out2 = d.path().join("out2");
    let st = granava()
        .args(["-q", "run"])
        .arg(&resolved)
        .arg("--out")
        .arg(&out2)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let s2 = summary(&out2);
    for k in [
        "steps",
        "max_speed_m_s",
        "runout_m",
        "affected_area_m2",
        "final_volume_m3",
    ] {
        assert_eq!(s[k], s2[k], "{k} differs on re-run");
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("plane.toml");
    std::fs::write(&scene, scene_text()).unwrap();
    let mut outs = vec![];
    for n in ["1", "2"] {
        let out = d.path().join(format!("t{n}"));
        let st = granava()
            .args(["-q", "--threads", n, "run"])
            .arg(&scene)
            .arg("--out")
            .arg(&out)
            .arg("--format")
            .arg("ascii")
            .output()
            .unwrap();
        assert!(st.status.success());
        outs.push(out);
    }
    for f in [
        "peak_depth_m.asc",
        "peak_pressure_kpa.asc",
        "deposit_depth_m.asc",
    ] {
        assert_eq!(
            std::fs::read(outs[0].join(f)).unwrap(),
            std::fs::read(outs[1].join(f)).unwrap(),
            "{f}"
        );
    }
}

#[test]
fn bad_scene_exits_non_zero_with_the_key_named() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("bad.toml");
    std::fs::write(&scene, scene_text().replace("thickness_m", "thikness_m")).unwrap();
    let st = granava()
        .args(["-q", "run"])
        .arg(&scene)
        .arg("--out")
        .arg(d.path().join("o"))
        .output()
        .unwrap();
    assert!(!st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(
        err.contains("thikness_m") && err.contains("bad.toml"),
        "{err}"
    );
    assert!(!d.path().join("o/summary.json").exists());
}

/// `granava resolution --at-time-s T` compares the cell sizes at a stated time (as the paper's
/// volumes at 200 s and 300 s are compared): every row ends at T on the `time` rule, with the
/// volume, front and deposit of `granava run` stopped at T at that cell size; without it the
/// rows are at rest; a time that is not positive is refused with the flag named.
#[test]
fn resolution_at_a_stated_time_is_the_run_stopped_there() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("plane.toml");
    std::fs::write(&scene, common::PLANE_SCENE).unwrap();
    let study = |extra: &[&str], out: &str| {
        let st = granava()
            .args(["-q", "resolution"])
            .arg(&scene)
            .args(["--cells", "10,5", "--out"])
            .arg(d.path().join(out))
            .args(extra)
            .output()
            .unwrap();
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
        common::read_csv(&d.path().join(out).join("resolution.csv"))
    };
    let col = |h: &[String], name: &str| h.iter().position(|x| x == name).unwrap();
    let (h, rows) = study(&["--at-time-s", "3"], "at3");
    assert_eq!(rows.len(), 2);
    for r in &rows {
        assert_eq!(r[col(&h, "stop_reason")], "time");
        assert_eq!(r[col(&h, "simulated_time_s")].parse::<f64>().unwrap(), 3.0);
        let cell = &r[col(&h, "cell_m")];
        let out = d.path().join(format!("run{cell}"));
        let st = granava()
            .args(["-q", "run"])
            .arg(&scene)
            .arg("--out")
            .arg(&out)
            .args([
                "--set",
                "numerics.stop=\"time\"",
                "--set",
                "numerics.stop_time_s=3",
            ])
            .args(["--set", &format!("terrain.synthetic.cell_m={cell}")])
            .status()
            .unwrap();
        assert!(st.success());
        let s = summary(&out);
        let num = |k: &str| r[col(&h, k)].parse::<f64>().unwrap();
        assert_eq!(num("volume_m3"), s["final_volume_m3"].as_f64().unwrap());
        assert_eq!(
            num("deposited_volume_m3"),
            s["deposited_volume_m3"].as_f64().unwrap()
        );
        assert_eq!(num("runout_m"), s["runout_m"].as_f64().unwrap());
        assert!(
            num("moving_volume_m3") > 0.5 * num("volume_m3"),
            "still sliding at 3 s"
        );
    }
    let (h, rows) = study(&[], "rest");
    for r in &rows {
        assert_eq!(r[col(&h, "stop_reason")], "at_rest");
        assert!(r[col(&h, "simulated_time_s")].parse::<f64>().unwrap() > 3.0);
    }
    let bad = granava()
        .args(["-q", "resolution"])
        .arg(&scene)
        .args(["--cells", "10", "--at-time-s", "-1", "--out"])
        .arg(d.path().join("bad"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let msg = String::from_utf8_lossy(&bad.stderr);
    assert!(msg.contains("--at-time-s"), "{msg}");
}

/// A 35° slope falling in +x (5 m cells, `ncols` × 16), flat from `flat_from_m` on; cells in
/// `nodata` (columns, rows; row 0 at the north) have no value.
fn write_slope_dem(
    p: &Path,
    ncols: usize,
    flat_from_m: f64,
    nodata: (std::ops::Range<usize>, std::ops::Range<usize>),
) {
    let (nr, cell) = (16, 5.0);
    let mut t = format!(
        "ncols {ncols}\nnrows {nr}\nxllcorner 0\nyllcorner 0\ncellsize {cell}\nNODATA_value -9999\n"
    );
    for r in 0..nr {
        for c in 0..ncols {
            let x = ((c as f64 + 0.5) * cell).min(flat_from_m);
            let z = 400.0 - x * 35f64.to_radians().tan();
            if nodata.0.contains(&c) && nodata.1.contains(&r) {
                t += "-9999 ";
            } else {
                t += &format!("{z:.3} ");
            }
        }
        t += "\n";
    }
    std::fs::write(p, t).unwrap();
}

/// A scene on `dem.asc` in `dir` releasing 1.5 m over 30 × 30 m near the top.
fn slope_scene(dir: &Path) -> std::path::PathBuf {
    let p = dir.join("scene.toml");
    std::fs::write(
        &p,
        "[terrain]\ndem = \"dem.asc\"\n[release]\npolygon = [[15.0, 25.0], [45.0, 25.0], [45.0, 55.0], [15.0, 55.0]]\nthickness_m = 1.5\n[friction]\nlaw = \"voellmy\"\nmu = 0.3\nxi = 1000.0\n[numerics]\nt_end_s = 120.0\n",
    )
    .unwrap();
    p
}

fn run_scene(scene: &Path, out: &Path) -> (serde_json::Value, String) {
    let o = granava()
        .args(["-q", "run"])
        .arg(scene)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "{err}");
    (summary(out), err)
}

#[test]
fn snow_that_leaves_across_the_dems_edge_is_counted_and_warned() {
    let d = tempfile::tempdir().unwrap();
    // 35° all the way down: no runout zone, the snow leaves at x = 200 m.
    write_slope_dem(&d.path().join("dem.asc"), 40, 1e9, (0..0, 0..0));
    let (s, err) = run_scene(&slope_scene(d.path()), &d.path().join("out"));
    let f = |k: &str| {
        s[k].as_f64()
            .unwrap_or_else(|| panic!("{k} in summary.json"))
    };
    let released = f("released_volume_m3");
    assert!(f("outflow_edge_volume_m3") > 0.5 * released, "{s}");
    assert_eq!(f("outflow_nodata_volume_m3"), 0.0);
    assert!(
        (f("outflow_fraction") - f("outflow_volume_m3") / (released + f("eroded_volume_m3"))).abs()
            < 1e-12
    );
    let warned = |w: &str| w.contains("LEFT THE TERRAIN") && w.contains("across its edge");
    assert!(
        s["warnings"]
            .as_array()
            .unwrap()
            .iter()
            .any(|w| warned(w.as_str().unwrap())),
        "{s}"
    );
    assert!(warned(&err), "{err}");
}

#[test]
fn snow_that_flows_into_nodata_is_counted_apart_from_the_edge() {
    let d = tempfile::tempdir().unwrap();
    // A long flat runout stops the snow before the edge; an 8-row × 4-column NODATA block
    // across the path at x = 75..95 m swallows what reaches it.
    write_slope_dem(&d.path().join("dem.asc"), 90, 150.0, (15..19, 4..12));
    let (s, err) = run_scene(&slope_scene(d.path()), &d.path().join("out"));
    let f = |k: &str| s[k].as_f64().unwrap();
    let released = f("released_volume_m3");
    assert!(f("outflow_nodata_volume_m3") > 0.1 * released, "{s}");
    assert!(f("outflow_edge_volume_m3") < 0.01 * released, "{s}");
    assert!(
        (f("outflow_edge_volume_m3") + f("outflow_nodata_volume_m3") - f("outflow_volume_m3"))
            .abs()
            < 1e-9 * released
    );
    assert!(f("mass_balance_rel_error") < 1e-10);
    assert!(
        err.contains("LEFT THE TERRAIN") && err.contains("into NODATA"),
        "{err}"
    );
}

#[test]
fn an_ensemble_counts_the_members_that_left_the_terrain() {
    let d = tempfile::tempdir().unwrap();
    write_slope_dem(&d.path().join("dem.asc"), 40, 1e9, (0..0, 0..0));
    slope_scene(d.path());
    let e = d.path().join("ens.toml");
    std::fs::write(
        &e,
        "scene = \"scene.toml\"\nmembers = 3\nseed = 3\n[[input]]\nname = \"friction.mu\"\ndist = { dist = \"uniform\", min = 0.25, max = 0.35 }\n[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [0.01]\n",
    )
    .unwrap();
    let out = d.path().join("haz");
    let o = granava()
        .args(["-q", "hazard"])
        .arg(&e)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("LEFT THE TERRAIN: 3 of 3 members"), "{err}");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("LEFT THE TERRAIN: 3 of 3 members"),
        "{report}"
    );
    let (h, rows) = common::read_csv(&out.join("members.csv"));
    let c = h
        .iter()
        .position(|x| x == "outflow_fraction")
        .expect("column");
    for r in &rows {
        assert!(r[c].parse::<f64>().unwrap() > 0.1, "{r:?}");
    }
}

#[test]
fn snapshot_files_keep_their_time_and_one_after_the_end_is_warned() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("plane.toml");
    std::fs::write(
        &scene,
        format!(
            "{}\n[output]\nsnapshots = [0.2, 0.25, 2.0, 10.01, 10.04, 5000.0]\n",
            common::PLANE_SCENE
        ),
    )
    .unwrap();
    let out = d.path().join("out");
    let o = granava()
        .args(["-q", "run"])
        .arg(&scene)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    for t in ["00000.2", "00000.25", "00002.0", "00010.01", "00010.04"] {
        for f in ["depth_m", "speed_m_s"] {
            let p = out.join(format!("snapshot_t{t}s_{f}.tif"));
            assert!(p.exists(), "{} missing", p.display());
        }
    }
    let snaps = std::fs::read_dir(&out)
        .unwrap()
        .filter(|e| {
            let n = e.as_ref().unwrap().file_name();
            n.to_string_lossy().starts_with("snapshot_t") && n.to_string_lossy().ends_with(".tif")
        })
        .count();
    assert_eq!(snaps, 10, "five times, two fields each");
    assert!(
        err.contains("output.snapshots") && err.contains("5000 s"),
        "{err}"
    );
    let s = summary(&out);
    assert!(
        s["warnings"]
            .as_array()
            .unwrap()
            .iter()
            .any(|w| w.as_str().unwrap().contains("5000 s")),
        "{s}"
    );
}

#[test]
fn grids_without_an_inner_cell_are_refused_and_three_cells_flow() {
    let d = tempfile::tempdir().unwrap();
    for (nc, nr) in [(2, 1), (2, 2), (1, 2), (2, 5), (3, 3)] {
        let cell = 10.0;
        let mut t = format!(
            "ncols {nc}\nnrows {nr}\nxllcorner 0\nyllcorner 0\ncellsize {cell}\nNODATA_value -9999\n"
        );
        for _ in 0..nr {
            for c in 0..nc {
                // 45° falling in +x.
                t += &format!("{:.3} ", 100.0 - (c as f64 + 0.5) * cell);
            }
            t += "\n";
        }
        std::fs::write(d.path().join("dem.asc"), t).unwrap();
        let (w, h) = (nc as f64 * cell, nr as f64 * cell);
        let p = d.path().join("scene.toml");
        std::fs::write(
            &p,
            format!(
                "[terrain]\ndem = \"dem.asc\"\n[release]\npolygon = [[0.0, 0.0], [{w}, 0.0], [{w}, {h}], [0.0, {h}]]\nthickness_m = 1.0\n[friction]\nlaw = \"voellmy\"\nmu = 0.2\nxi = 1000.0\n"
            ),
        )
        .unwrap();
        let out = d.path().join(format!("out{nc}x{nr}"));
        let o = granava()
            .args(["-q", "run"])
            .arg(&p)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        if nc < 3 || nr < 3 {
            // It used to report "everything at rest, max speed 0" although mass moved.
            assert!(!o.status.success(), "{nc}×{nr} accepted");
            assert!(
                err.contains(&format!("{nc} × {nr} cells")) && err.contains("at least 3 × 3"),
                "{err}"
            );
        } else {
            assert!(o.status.success(), "{err}");
            let s = summary(&out);
            assert!(s["max_speed_m_s"].as_f64().unwrap() > 1.0, "{s}");
            assert!(s["outflow_volume_m3"].as_f64().unwrap() > 0.0, "{s}");
        }
    }
}

#[test]
fn a_run_to_an_unreachable_t_end_is_warned_before_it_starts() {
    let d = tempfile::tempdir().unwrap();
    let scene = d.path().join("plane.toml");
    std::fs::write(
        &scene,
        format!(
            "{}\n[numerics]\nstop = \"t_end\"\nt_end_s = 1e12\nmax_steps = 200\n",
            common::PLANE_SCENE
        ),
    )
    .unwrap();
    let o = granava()
        .args(["-q", "run"])
        .arg(&scene)
        .arg("--out")
        .arg(d.path().join("out"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    let first = err.lines().next().unwrap_or("");
    assert!(
        first.contains("numerics.t_end_s") && first.contains("numerics.max_steps = 200"),
        "{err}"
    );
}

/// #38 item 5: a path that is not UTF-8 (an argument, the current folder a relative one is
/// taken from) is refused before any work, naming it; it used to panic in a sharded hazard run
/// ("the header serialises"), leave an empty `scene.resolved.toml` after a run that exited 0,
/// and make an edited calibration look unchanged. Every case is tried; all failures are listed.
#[test]
fn non_utf8_paths_are_refused_at_the_start_naming_them() {
    use std::ffi::OsStr;
    use std::os::unix::ffi::OsStrExt as _;
    let d = tempfile::tempdir().unwrap();
    let bad = d.path().join(OsStr::from_bytes(b"caf\xe9 folder"));
    std::fs::create_dir(&bad).unwrap();
    let ok = d.path().join("plain");
    std::fs::create_dir(&ok).unwrap();
    for dir in [&bad, &ok] {
        std::fs::write(dir.join("plane.toml"), common::PLANE_SCENE).unwrap();
        let ens = "scene = \"plane.toml\"\nmembers = 2\nseed = 1\n\n[[input]]\nname = \"friction.mu\"\ndist = { dist = \"uniform\", min = 0.25, max = 0.35 }\n\n[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [0.01]\n";
        std::fs::write(dir.join("ens.toml"), ens).unwrap();
    }
    type Case<'a> = (&'a str, Vec<std::ffi::OsString>, &'a Path);
    let cases: Vec<Case> = vec![
        (
            "run: the scene in a non-UTF-8 folder",
            vec![
                "run".into(),
                bad.join("plane.toml").into(),
                "--out".into(),
                ok.join("o1").into(),
            ],
            d.path(),
        ),
        (
            "run: --out a non-UTF-8 folder",
            vec![
                "run".into(),
                ok.join("plane.toml").into(),
                "--out".into(),
                bad.join("o2").into(),
            ],
            d.path(),
        ),
        (
            "hazard --shard: the ensemble in a non-UTF-8 folder",
            vec![
                "hazard".into(),
                bad.join("ens.toml").into(),
                "--out".into(),
                ok.join("o3").into(),
                "--shard".into(),
                "1/2".into(),
            ],
            d.path(),
        ),
        (
            "hazard: --out a non-UTF-8 folder",
            vec![
                "hazard".into(),
                ok.join("ens.toml").into(),
                "--out".into(),
                bad.join("o4").into(),
            ],
            d.path(),
        ),
        (
            "run: relative paths from a non-UTF-8 current folder",
            vec![
                "run".into(),
                "plane.toml".into(),
                "--out".into(),
                "o5".into(),
            ],
            &bad,
        ),
    ];
    let mut failures = Vec::new();
    for (case, args, cwd) in &cases {
        let o = granava()
            .arg("-q")
            .args(args)
            .current_dir(cwd)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        if o.status.success() || err.contains("panicked") {
            failures.push(format!("{case}: exit {:?}\n{err}", o.status.code()));
        } else if !(err.contains("not valid UTF-8")
            && err.contains("caf\u{FFFD} folder")
            && err.contains("rename"))
        {
            failures.push(format!(
                "{case}: the message neither names the path nor says the fix:\n{err}"
            ));
        }
    }
    let written: Vec<_> = ["o1", "o2", "o3", "o4", "o5"]
        .iter()
        .flat_map(|o| [ok.join(o), bad.join(o)])
        .filter(|p| p.exists())
        .collect();
    if !written.is_empty() {
        failures.push(format!("output folders made: {written:?}"));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}
