//! `granava hazard` and `granava merge` end to end on tiny ensembles of the inclined plane:
//! bit-identical maps across shards, thread counts and resumed runs; failed members left out;
//! probabilities against an independent computation; percentiles; bad input.

use crate::common;

use common::{granava, root};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;

fn test_ensemble() -> PathBuf {
    root().join("configs/hazard-test.toml")
}

fn run(args: &[&str]) -> Output {
    granava().arg("--quiet").args(args).output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let o = run(args);
    assert!(
        o.status.success(),
        "granava {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn fails(args: &[&str]) -> String {
    let o = run(args);
    assert!(
        !o.status.success(),
        "granava {args:?} should have failed:\n{}",
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Every raster (.tif) in a directory, by name.
fn rasters(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        let n = p.file_name().unwrap().to_string_lossy().into_owned();
        if n.ends_with(".tif") {
            m.insert(n, std::fs::read(&p).unwrap());
        }
    }
    m
}

/// members.csv without its wall-time column.
fn members_no_wall(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("members.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string())
        .collect()
}

fn members(dir: &Path) -> Vec<BTreeMap<String, String>> {
    let mut rd = csv::Reader::from_path(dir.join("members.csv")).unwrap();
    let h = rd.headers().unwrap().clone();
    rd.records()
        .map(|r| {
            let r = r.unwrap();
            h.iter()
                .zip(r.iter())
                .map(|(a, b)| (a.to_string(), b.to_string()))
                .collect()
        })
        .collect()
}

fn assert_same_maps(a: &Path, b: &Path) {
    let (ra, rb) = (rasters(a), rasters(b));
    assert!(ra.len() >= 10, "expected the rasters in {}", a.display());
    assert_eq!(ra.keys().collect::<Vec<_>>(), rb.keys().collect::<Vec<_>>());
    for (k, v) in &ra {
        assert!(
            v == &rb[k],
            "{k} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
    assert_eq!(members_no_wall(a), members_no_wall(b));
}

fn write_ensemble(dir: &Path, body: &str) -> PathBuf {
    let p = dir.join("ens.toml");
    let scene = root().join("configs/inclined-plane.toml");
    std::fs::write(&p, format!("scene = {:?}\n{body}", scene.to_str().unwrap())).unwrap();
    p
}

#[test]
fn shards_merge_to_the_unsharded_maps_bit_for_bit() {
    let t = tempfile::tempdir().unwrap();
    let one = t.path().join("one");
    let parts = t.path().join("parts");
    let merged = t.path().join("merged");
    let out = ok(&["hazard", s(&test_ensemble()), "--out", s(&one)]);
    assert!(out.contains("prob_peak_pressure_kpa_gt_1.png"), "{out}");
    for f in [
        "prob_peak_pressure_kpa_gt_1.tif",
        "prob_peak_pressure_kpa_gt_30.tif",
        "prob_peak_depth_m_gt_0.01.tif",
        "ci_low_prob_peak_pressure_kpa_gt_3.tif",
        "ci_high_prob_peak_pressure_kpa_gt_3.tif",
        "p50_peak_depth_m.tif",
        "p90_peak_depth_m.tif",
        "members.csv",
        "ensemble.resolved.toml",
        "runout_exceedance.csv",
        "runout_exceedance.png",
        "prob_peak_pressure_kpa_gt_1.png",
        "report.md",
    ] {
        assert!(one.join(f).is_file(), "{f} missing");
    }
    assert!(!one.join("checkpoint.gvpart").exists());
    for k in 1..=3 {
        let o = ok(&[
            "hazard",
            s(&test_ensemble()),
            "--shard",
            &format!("{k}/3"),
            "--out",
            s(&parts),
        ]);
        assert!(o.contains(&format!("part-{k:04}-of-0003.gvpart")), "{o}");
    }
    // Shard K of 3 over 12 members: 4 members each, contiguous.
    let part2 = parts.join("part-0002-of-0003.gvpart");
    assert!(part2.is_file());
    let names: Vec<String> = (1..=3)
        .map(|k| s(&parts.join(format!("part-{k:04}-of-0003.gvpart"))).to_string())
        .collect();
    let mut args = vec!["merge"];
    args.extend(names.iter().map(|n| n.as_str()));
    args.extend(["--out", s(&merged)]);
    ok(&args);
    assert_same_maps(&one, &merged);
    let m = members(&merged);
    assert_eq!(m.len(), 12);
    assert!(
        m.iter()
            .enumerate()
            .all(|(k, r)| r["member"] == k.to_string())
    );

    // Merge errors: a part twice, a part missing, truncated and corrupt files.
    let e = fails(&[
        "merge",
        &names[0],
        &names[0],
        &names[1],
        &names[2],
        "--out",
        s(&merged),
    ]);
    assert!(e.contains("0–3") && e.contains("in both"), "{e}");
    let e = fails(&["merge", &names[0], &names[2], "--out", s(&merged)]);
    assert!(
        e.contains("missing") && e.contains("4–7") && e.contains("part-0002-of-0003.gvpart"),
        "{e}"
    );
    let bytes = std::fs::read(&part2).unwrap();
    let trunc = t.path().join("trunc.gvpart");
    std::fs::write(&trunc, &bytes[..bytes.len() / 2]).unwrap();
    let e = fails(&[
        "merge",
        &names[0],
        s(&trunc),
        &names[2],
        "--out",
        s(&merged),
    ]);
    assert!(e.contains("trunc.gvpart") && e.contains("truncated"), "{e}");
    let mut bad = bytes.clone();
    let k = bad.len() - 100;
    bad[k] ^= 0x55;
    let corrupt = t.path().join("corrupt.gvpart");
    std::fs::write(&corrupt, &bad).unwrap();
    let e = fails(&[
        "merge",
        &names[0],
        s(&corrupt),
        &names[2],
        "--out",
        s(&merged),
    ]);
    assert!(
        e.contains("corrupt.gvpart") && e.contains("checksum"),
        "{e}"
    );
    let junk = t.path().join("junk.gvpart");
    std::fs::write(&junk, b"hello").unwrap();
    let e = fails(&["merge", s(&junk), "--out", s(&merged)]);
    assert!(e.contains("not a granava partial file"), "{e}");

    // Parts of a different configuration (another seed) and of a different grid.
    let other = t.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    let text = std::fs::read_to_string(test_ensemble()).unwrap();
    let scene = root().join("configs/inclined-plane.toml");
    let text = text.replace("\"inclined-plane.toml\"", &format!("{:?}", s(&scene)));
    let seed8 = other.join("seed8.toml");
    std::fs::write(&seed8, text.replace("seed = 7", "seed = 8")).unwrap();
    ok(&["hazard", s(&seed8), "--shard", "2/3", "--out", s(&other)]);
    let e = fails(&[
        "merge",
        &names[0],
        s(&other.join("part-0002-of-0003.gvpart")),
        &names[2],
        "--out",
        s(&merged),
    ]);
    assert!(
        e.contains("configuration") && e.contains("config hash"),
        "{e}"
    );
    let coarse_scene = other.join("coarse.toml");
    std::fs::write(
        &coarse_scene,
        std::fs::read_to_string(&scene)
            .unwrap()
            .replace("cell_m = 5.0", "cell_m = 10.0"),
    )
    .unwrap();
    let coarse = other.join("coarse-ens.toml");
    std::fs::write(
        &coarse,
        text.replace(
            &format!("{:?}", s(&scene)),
            &format!("{:?}", s(&coarse_scene)),
        ),
    )
    .unwrap();
    let cdir = other.join("coarse");
    ok(&["hazard", s(&coarse), "--shard", "3/3", "--out", s(&cdir)]);
    let e = fails(&[
        "merge",
        &names[0],
        &names[1],
        s(&cdir.join("part-0003-of-0003.gvpart")),
        "--out",
        s(&merged),
    ]);
    assert!(e.contains("grid") && e.contains("10 m"), "{e}");
}

#[test]
fn maps_do_not_depend_on_the_thread_count() {
    let t = tempfile::tempdir().unwrap();
    let (a, b) = (t.path().join("t1"), t.path().join("t2"));
    ok(&[
        "--threads",
        "1",
        "hazard",
        s(&test_ensemble()),
        "--out",
        s(&a),
    ]);
    ok(&[
        "hazard",
        s(&test_ensemble()),
        "--threads",
        "2",
        "--out",
        s(&b),
    ]);
    assert_same_maps(&a, &b);
}

#[test]
fn a_killed_run_resumes_without_counting_a_member_twice() {
    let t = tempfile::tempdir().unwrap();
    let (one, killed) = (t.path().join("one"), t.path().join("killed"));
    ok(&["hazard", s(&test_ensemble()), "--out", s(&one)]);
    let o = granava()
        .args([
            "--quiet",
            "hazard",
            s(&test_ensemble()),
            "--out",
            s(&killed),
        ])
        .env("GRANAVA_HAZARD_STOP_AFTER", "5")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--resume") && e.contains("checkpoint"), "{e}");
    assert!(killed.join("checkpoint.gvpart").is_file());
    assert!(!killed.join("prob_peak_pressure_kpa_gt_1.tif").exists());
    let out = ok(&[
        "hazard",
        s(&test_ensemble()),
        "--out",
        s(&killed),
        "--resume",
    ]);
    assert!(out.contains("7 run now"), "{out}");
    assert!(!killed.join("checkpoint.gvpart").exists());
    assert_same_maps(&one, &killed);
    let report = std::fs::read_to_string(killed.join("report.md")).unwrap();
    assert!(report.contains("5 members resumed"), "{report}");

    // A shard resumes too; a checkpoint of another configuration is refused.
    let sh = t.path().join("shard");
    let o = granava()
        .args([
            "--quiet",
            "hazard",
            s(&test_ensemble()),
            "--shard",
            "1/2",
            "--out",
            s(&sh),
        ])
        .env("GRANAVA_HAZARD_STOP_AFTER", "2")
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(sh.join("checkpoint-0001-of-0002.gvpart").is_file());
    let text = std::fs::read_to_string(test_ensemble()).unwrap();
    let scene = root().join("configs/inclined-plane.toml");
    let changed = t.path().join("changed.toml");
    std::fs::write(
        &changed,
        text.replace("\"inclined-plane.toml\"", &format!("{:?}", s(&scene)))
            .replace("min = 0.2, max = 0.35", "min = 0.2, max = 0.36"),
    )
    .unwrap();
    let e = fails(&[
        "hazard",
        s(&changed),
        "--shard",
        "1/2",
        "--out",
        s(&sh),
        "--resume",
    ]);
    assert!(e.contains("different ensemble configuration"), "{e}");
    ok(&[
        "hazard",
        s(&test_ensemble()),
        "--shard",
        "1/2",
        "--out",
        s(&sh),
        "--resume",
    ]);
    ok(&[
        "hazard",
        s(&test_ensemble()),
        "--shard",
        "2/2",
        "--out",
        s(&sh),
    ]);
    let merged = t.path().join("merged");
    ok(&[
        "merge",
        s(&sh.join("part-0001-of-0002.gvpart")),
        s(&sh.join("part-0002-of-0002.gvpart")),
        "--out",
        s(&merged),
    ]);
    assert_same_maps(&one, &merged);
}

#[test]
fn failed_members_are_recorded_and_left_out_of_the_counts() {
    let t = tempfile::tempdir().unwrap();
    // μ < 0 is rejected by the scene: about a third of the members fail.
    let ens = write_ensemble(
        t.path(),
        r#"members = 12
seed = 3
[[input]]
name = "friction.mu"
dist = { dist = "uniform", min = -0.2, max = 0.4 }
[[threshold]]
field = "peak_depth_m"
values = [0.01]
"#,
    );
    let out = t.path().join("out");
    let o = ok(&["hazard", s(&ens), "--out", s(&out)]);
    let m = members(&out);
    let failed: Vec<_> = m.iter().filter(|r| r["status"] == "failed").collect();
    let n_ok = m.len() - failed.len();
    assert!(!failed.is_empty() && n_ok > 0, "{o}");
    for r in &failed {
        assert!(r["friction.mu"].parse::<f64>().unwrap() < 0.0);
        assert!(r["reason"].contains("friction.mu"), "{:?}", r["reason"]);
    }
    assert!(
        o.contains(&format!("({n_ok} ok, {} failed)", failed.len())),
        "{o}"
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains(&format!("{n_ok} ok, {} failed", failed.len())));
    // Every successful member covers the release area: p = 1 there, over n_ok members.
    let p = granava::io::read_raster(&out.join("prob_peak_depth_m_gt_0.01.tif")).unwrap();
    let (i, j) = p.geom.cell_of(50.0, 0.0).unwrap();
    assert_eq!(p.get(i, j), 1.0);
    // The unconditional probability is bounded whatever the failed members did: per cell
    // [k/N, (k + f)/N], k = p̂·n_ok, N all members; the report says so.
    let f = failed.len() as f64;
    let all = m.len() as f64;
    let lo =
        granava::io::read_raster(&out.join("bound_low_prob_peak_depth_m_gt_0.01.tif")).unwrap();
    let hi =
        granava::io::read_raster(&out.join("bound_high_prob_peak_depth_m_gt_0.01.tif")).unwrap();
    let mut checked = 0;
    for ((p, l), h) in p.data.iter().zip(&lo.data).zip(&hi.data) {
        if p.is_finite() {
            let k = (p * n_ok as f64).round();
            // GeoTIFF rasters hold f32.
            assert_eq!(*l, (k / all) as f32 as f64);
            assert_eq!(*h, ((k + f) / all) as f32 as f64);
            assert!(l <= p && (*p as f32 as f64) <= (h + 1e-7));
            checked += 1;
        }
    }
    assert!(checked > 0);
    assert!(
        report.contains(&format!(
            "the share of all {} members that exceed lies in [k/{}, (k + {})/{}]",
            m.len(),
            m.len(),
            failed.len(),
            m.len()
        )),
        "{report}"
    );
    // 12 members cannot resolve the 1 % contour: the console and the report say so.
    let e = granava::hazard::Ensemble::load(&ens, None).unwrap();
    assert!(
        e.warnings(12).iter().any(|w| w
            .starts_with("with 12 members the lowest contour drawn, p = 0.01, is NOT resolved")),
        "{:?}",
        e.warnings(12)
    );
    assert!(e.lowest_contour(381).0 && !e.lowest_contour(380).0);
    assert!(
        report.contains("**Contours: the lowest contour drawn, p = 0.01, is NOT resolved"),
        "{report}"
    );
    assert!(
        report.contains("it needs 380 effective members: 381 successful members"),
        "{report}"
    );
}

#[test]
fn probabilities_equal_an_independent_count_over_single_runs() {
    let t = tempfile::tempdir().unwrap();
    let dir = t.path().join("ens");
    ok(&["hazard", s(&test_ensemble()), "--out", s(&dir)]);
    let m = members(&dir);
    assert_eq!(m.len(), 12);
    // Re-run every member with `granava run --set` from its members.csv row (values written
    // in shortest round-trip form) and count the exceedances independently.
    let mut count: Vec<u32> = Vec::new();
    let mut geom = None;
    let mut thick = Vec::new();
    for r in &m {
        let d = t.path().join(format!("m{}", r["member"]));
        ok(&[
            "run",
            s(&root().join("configs/inclined-plane.toml")),
            "--out",
            s(&d),
            "--set",
            &format!("friction.mu={}", r["friction.mu"]),
            "--set",
            &format!("release.thickness_m={}", r["release.thickness_m"]),
        ]);
        let p = granava::io::read_raster(&d.join("peak_pressure_kpa.tif")).unwrap();
        count.resize(p.data.len(), 0);
        for (c, v) in count.iter_mut().zip(&p.data) {
            *c += (*v > 3.0) as u32;
        }
        geom = Some(p.geom.clone());
        thick.push(r["release.thickness_m"].parse::<f64>().unwrap());
    }
    let prob = granava::io::read_raster(&dir.join("prob_peak_pressure_kpa_gt_3.tif")).unwrap();
    assert!(prob.geom.same_grid(geom.as_ref().unwrap()));
    for (c, (p, n)) in prob.data.iter().zip(&count).enumerate() {
        // GeoTIFF rasters hold f32.
        assert_eq!(*p, (*n as f64 / 12.0) as f32 as f64, "cell {c}");
    }
    // Monotone outcome: in the middle of the release the peak depth is the release thickness
    // (slope-normal), so P(depth > 2 m) there is the fraction of members thicker than 2 m.
    let depth_p50 = granava::io::read_raster(&dir.join("p50_peak_depth_m.tif")).unwrap();
    let (i, j) = depth_p50.geom.cell_of(50.0, 0.0).unwrap();
    let mut sorted = thick.clone();
    sorted.sort_by(f64::total_cmp);
    let median = 0.5 * (sorted[5] + sorted[6]);
    let got = depth_p50.get(i, j);
    assert!(
        (got / median).ln().abs() < 0.2,
        "p50 depth in the release {got} vs median thickness {median}"
    );
}

#[test]
fn percentile_of_a_deterministic_member_is_its_field_within_a_bin() {
    let t = tempfile::tempdir().unwrap();
    let ens = write_ensemble(
        t.path(),
        r#"members = 3
seed = 1
[[percentile]]
field = "peak_depth_m"
values = [10, 50, 90]
[[percentile]]
field = "peak_pressure_kpa"
values = [50]
[[threshold]]
field = "peak_pressure_kpa"
values = [1.0]
"#,
    );
    let out = t.path().join("out");
    ok(&["hazard", s(&ens), "--out", s(&out)]);
    let single = t.path().join("single");
    ok(&[
        "run",
        s(&root().join("configs/inclined-plane.toml")),
        "--out",
        s(&single),
    ]);
    let ratio = 10f64.powf(1.0 / 20.0);
    for (pct, field, floor) in [
        ("p50_peak_depth_m.tif", "peak_depth_m.tif", 0.01),
        ("p10_peak_depth_m.tif", "peak_depth_m.tif", 0.01),
        ("p90_peak_depth_m.tif", "peak_depth_m.tif", 0.01),
        ("p50_peak_pressure_kpa.tif", "peak_pressure_kpa.tif", 0.01),
    ] {
        let p = granava::io::read_raster(&out.join(pct)).unwrap();
        let v = granava::io::read_raster(&single.join(field)).unwrap();
        let mut reached = 0;
        for (a, b) in p.data.iter().zip(&v.data) {
            if *b >= floor {
                reached += 1;
                assert!((a / b).max(b / a) <= ratio * 1.000001, "{pct}: {a} vs {b}");
            } else {
                assert_eq!(*a, 0.0, "{pct}: {a} vs {b}");
            }
        }
        assert!(reached > 100);
    }
    let p = granava::io::read_raster(&out.join("prob_peak_pressure_kpa_gt_1.tif")).unwrap();
    assert!(p.data.iter().all(|v| *v == 0.0 || *v == 1.0));
}

#[test]
fn a_posterior_drives_the_members() {
    let t = tempfile::tempdir().unwrap();
    let csv = t.path().join("posterior.csv");
    let mut text = String::from("draw,chain,friction.mu,friction.xi,log_posterior\n");
    for k in 0..8 {
        text += &format!(
            "{k},{},{},{},-1.5\n",
            k % 2,
            0.2 + 0.01 * k as f64,
            800 + 50 * k
        );
    }
    std::fs::write(&csv, text).unwrap();
    let body = format!(
        r#"members = 8
seed = 5
design = "sobol"
[posterior]
csv = {:?}
[[input]]
name = "release.thickness_m"
dist = {{ dist = "uniform", min = 1.0, max = 2.0 }}
[[threshold]]
field = "peak_speed_m_s"
values = [5.0]
"#,
        s(&csv)
    );
    let ens = write_ensemble(t.path(), &body);
    let out = t.path().join("out");
    ok(&["hazard", s(&ens), "--out", s(&out)]);
    let m = members(&out);
    assert_eq!(m.len(), 8);
    let mut rows = Vec::new();
    for r in &m {
        let row: usize = r["posterior_row"].parse().unwrap();
        let mu: f64 = r["friction.mu"].parse().unwrap();
        assert_eq!(mu, 0.2 + 0.01 * row as f64);
        rows.push(row);
    }
    // Stratified over the rows: a Sobol design of 8 points takes every row once.
    rows.sort();
    assert_eq!(rows, (0..8).collect::<Vec<_>>());
    // A name both an input and a posterior column is refused.
    let both = body.replace("release.thickness_m", "friction.mu");
    let ens = write_ensemble(t.path(), &both);
    let e = fails(&["hazard", s(&ens), "--out", s(&out)]);
    assert!(e.contains("both an [[input]] and a column"), "{e}");
}

#[test]
fn bad_ensembles_are_refused_with_a_clear_message() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("out");
    let thr = "[[threshold]]\nfield = \"peak_pressure_kpa\"\nvalues = [1.0]\n";
    let cases: Vec<(String, &[&str])> = vec![
        (
            format!(
                "members = 4\nseed = 1\n[[input]]\nname = \"friction.mu\"\ndist = {{ dist = \"normal\", mean = 0.2, sd = 0.0 }}\n{thr}"
            ),
            &["input[0] `friction.mu`", "`sd` must be > 0"],
        ),
        (
            format!(
                "members = 4\nseed = 1\n[[input]]\nname = \"friction.mu\"\ndist = {{ dist = \"uniform\", min = 0.3, max = 0.3 }}\n{thr}"
            ),
            &["`min` must be less than `max`"],
        ),
        (
            format!(
                "members = 4\nseed = 1\n[[input]]\nname = \"friction.mu\"\ndist = {{ dist = \"lognormal\", mu = 0.0, sigma = -1.0 }}\n{thr}"
            ),
            &["`sigma` must be > 0"],
        ),
        (
            "members = 4\nseed = 1\n[[threshold]]\nfield = \"peak_presure\"\nvalues = [1.0]\n"
                .into(),
            &[
                "unknown field `peak_presure`",
                "peak_pressure_kpa, peak_depth_m, peak_speed_m_s",
            ],
        ),
        (
            format!(
                "members = 4\nseed = 1\n[[input]]\nname = \"friction.muu\"\ndist = {{ dist = \"uniform\", min = 0.2, max = 0.3 }}\n{thr}"
            ),
            &["friction.muu", "does not accept this parameter"],
        ),
        (
            format!(
                "members = 4\nseed = 1\n[[input]]\nname = \"release.polygon\"\ndist = {{ dist = \"uniform\", min = 0.2, max = 0.3 }}\n{thr}"
            ),
            &["release.polygon", "does not accept this parameter"],
        ),
        (
            format!("memebers = 4\nseed = 1\n{thr}"),
            &["unknown field `memebers`"],
        ),
        (
            format!("members = 4\nseed = 1\n{thr}[output]\ncheckpoint = 3\n"),
            &["unknown field `checkpoint`"],
        ),
        (
            format!(
                "members = 4\nseed = 1\n[[input]]\nnme = \"friction.mu\"\ndist = {{ dist = \"uniform\", min = 0.2, max = 0.3 }}\n{thr}"
            ),
            &["unknown field `nme`"],
        ),
        (
            format!(
                "members = 4\nseed = 1\n[[input]]\nname = \"friction.mu\"\ndist = {{ dist = \"uniform\", min = 0.2, max = 0.3, sd = 1.0 }}\n{thr}"
            ),
            &["unknown field `sd`"],
        ),
        ("members = 4\nseed = 1\n".into(), &["nothing to map"]),
        // sobol_burley gives unspecified values beyond 2^16 points: refused at load.
        (
            format!(
                "members = 65537\nseed = 1\ndesign = \"sobol\"\n[[input]]\nname = \"friction.mu\"\ndist = {{ dist = \"uniform\", min = 0.2, max = 0.3 }}\n{thr}"
            ),
            &["`members` = 65537", "at most 65536", "latin_hypercube"],
        ),
        (
            format!(
                "members = 4\nseed = 1\n[[percentile]]\nfield = \"peak_depth_m\"\nvalues = [100]\n{thr}"
            ),
            &["percentile[0]", "not in (0, 100)"],
        ),
        (
            format!(
                "members = 4\nseed = 1\n[posterior]\ncsv = \"/nonexistent/posterior.csv\"\n{thr}"
            ),
            &["posterior", "cannot read"],
        ),
    ];
    for (body, needles) in cases {
        let ens = write_ensemble(t.path(), &body);
        let e = fails(&["hazard", s(&ens), "--out", s(&out)]);
        for n in needles {
            assert!(
                e.contains(n),
                "expected {n:?} in the error for\n{body}\ngot: {e}"
            );
        }
    }
    let e = fails(&[
        "hazard",
        s(&test_ensemble()),
        "--shard",
        "4/3",
        "--out",
        s(&out),
    ]);
    assert!(e.contains("K/N"), "{e}");
    let e = fails(&[
        "hazard",
        s(&test_ensemble()),
        "--shard",
        "0/3",
        "--out",
        s(&out),
    ]);
    assert!(e.contains("K/N"), "{e}");
}

/// `[posterior] calibration`: one `granava hazard` calibrates first (the posterior is
/// missing), reuses the posterior while the calibration is unchanged, calibrates again when it
/// changes, and a shard refuses to calibrate. A twin of the inclined plane made with μ = 0.3;
/// ~15 simulations and 8 members of ~0.05 s.
#[test]
fn a_named_calibration_runs_first_and_its_posterior_is_reused() {
    let t = tempfile::tempdir().unwrap();
    let site = t.path().join("site");
    ok(&[
        "observe",
        s(&root().join("configs/inclined-plane.toml")),
        "--out",
        s(&site),
        "--set",
        "friction.mu=0.3",
    ]);
    let calib = t.path().join("calib.toml");
    let calib_body = |seed: u64| {
        format!(
            "site = {:?}\n\
             [[parameter]]\nname = \"friction.mu\"\nmin = 0.15\nmax = 0.45\n\
             [bayes]\ndesign = 8\nactive = 4\nbatch = 4\nchains = 2\nsteps = 3000\nrerun = 2\nsobol_samples = 256\nseed = {seed}\n\
             [likelihood]\nrunout_sigma_m = 10.0\narea_sigma = 0.02\n",
            s(&site.join("site.toml"))
        )
    };
    std::fs::write(&calib, calib_body(1)).unwrap();
    let body = r#"scene = "PLANE"
members = 8
seed = 3
[posterior]
csv = "calib-out/posterior.csv"
calibration = "calib.toml"
[[threshold]]
field = "peak_pressure_kpa"
values = [1.0]
"#
    .replace("PLANE", s(&root().join("configs/inclined-plane.toml")));
    let ens = t.path().join("ens.toml");
    std::fs::write(&ens, body).unwrap();
    let post = t.path().join("calib-out/posterior.csv");
    let out = t.path().join("out");

    // A shard does not calibrate: it names the command to run first.
    let e = fails(&["hazard", s(&ens), "--out", s(&out), "--shard", "1/2"]);
    assert!(
        e.contains("does not exist yet") && e.contains("granava calibrate"),
        "{e}"
    );
    assert!(!post.exists());

    let first = ok(&["hazard", s(&ens), "--out", s(&out)]);
    assert!(first.contains("calibrating first"), "{first}");
    let drawn = std::fs::read(&post).expect("the calibration wrote the posterior");
    let rows = String::from_utf8_lossy(&drawn).lines().count() - 1;
    let m = members(&out);
    assert_eq!(m.len(), 8);
    // Every member's μ is one of the posterior's draws: the members came from it.
    let text = String::from_utf8_lossy(&drawn).into_owned();
    for r in &m {
        let row: usize = r["posterior_row"].parse().unwrap();
        assert!(row < rows);
        let mu = &r["friction.mu"];
        let line = text.lines().nth(row + 1).unwrap();
        let v: f64 = line.split(',').nth(2).unwrap().parse().unwrap();
        assert_eq!(mu.parse::<f64>().unwrap(), v, "member {r:?} vs draw {line}");
    }
    let maps = rasters(&out);

    // Unchanged calibration: reused, the posterior and the maps stay the same.
    let again = ok(&["hazard", s(&ens), "--out", s(&out)]);
    assert!(
        again.contains("unchanged") && !again.contains("calibrating first"),
        "{again}"
    );
    assert_eq!(std::fs::read(&post).unwrap(), drawn);
    assert_eq!(rasters(&out), maps);
    // Now a shard may run: the posterior is current.
    ok(&[
        "hazard",
        s(&ens),
        "--out",
        s(&t.path().join("parts")),
        "--shard",
        "1/2",
    ]);

    // An edited calibration makes the posterior stale: calibrated again.
    std::fs::write(&calib, calib_body(2)).unwrap();
    let e = fails(&["hazard", s(&ens), "--out", s(&out), "--shard", "2/2"]);
    assert!(e.contains("made by a different calibration"), "{e}");
    let third = ok(&["hazard", s(&ens), "--out", s(&out)]);
    assert!(third.contains("calibrating first"), "{third}");
    assert_ne!(std::fs::read(&post).unwrap(), drawn);
}

/// #38 item 12: Ctrl-C finishes the members under way, keeps them in the checkpoint and says
/// so, with the command that carries on; the folder's lock goes.
#[test]
fn ctrl_c_keeps_the_members_done_and_says_how_to_resume() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("hz");
    let ens = write_ensemble(
        t.path(),
        &std::fs::read_to_string(test_ensemble())
            .unwrap()
            .replace("scene = \"inclined-plane.toml\"\n", "")
            .replace("members = 12", "members = 400"),
    );
    let child = granava()
        .args(["--quiet", "hazard", s(&ens), "--out", s(&out)])
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    for _ in 0..600 {
        if out.join(".granava.lock").exists() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let kill = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let o = child.wait_with_output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{e}");
    assert!(
        e.contains("interrupted") && e.contains("kept in the checkpoint") && e.contains("--resume"),
        "{e}"
    );
    assert!(out.join("checkpoint.gvpart").is_file());
    assert!(!out.join(".granava.lock").exists());
    assert!(!out.join("manifest.json").exists());
}

/// #38 item 13: what used to fail only after every member (or the calibration) had run is
/// refused when the ensemble is read, naming the key and the fix: a threshold whose map's file
/// name no file system takes (1e-300 written out), an `[[input]]` that changes the grid away
/// from its median (every member failed at run time), and `--out` the posterior's own folder
/// (it calibrated, then refused). Every case is tried; all failures are listed.
#[test]
fn late_failures_are_refused_when_the_ensemble_is_read() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("plane.toml"), common::PLANE_SCENE).unwrap();
    let head = "scene = \"plane.toml\"\nmembers = 4\nseed = 1\n";
    let mu = "[[input]]\nname = \"friction.mu\"\ndist = { dist = \"uniform\", min = 0.25, max = 0.35 }\n";
    let thr = "[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [0.01]\n";
    let cases = [
        (
            "threshold 1e-300",
            format!("{head}{mu}[[threshold]]\nfield = \"peak_depth_m\"\nvalues = [1e-300]\n"),
            vec!["threshold[0]", "file name", "fewer digits"],
        ),
        (
            "threshold 1e300",
            format!("{head}{mu}[[threshold]]\nfield = \"peak_pressure_kpa\"\nvalues = [1e300]\n"),
            vec!["threshold[0]", "fewer digits"],
        ),
        (
            "a cell size drawn around the scene's",
            format!(
                "{head}[[input]]\nname = \"terrain.synthetic.cell_m\"\ndist = {{ dist = \"uniform\", min = 4.0, max = 6.0 }}\n{thr}"
            ),
            vec![
                "terrain.synthetic.cell_m",
                "changes the scene's grid",
                "drop the input",
            ],
        ),
    ];
    let mut failures = Vec::new();
    for (case, text, wanted) in &cases {
        let p = d.path().join("ens.toml");
        std::fs::write(&p, text).unwrap();
        match granava::hazard::Ensemble::load(&p, None) {
            Ok(_) => failures.push(format!("{case}: accepted")),
            Err(e) => {
                let m = e.to_string();
                if let Some(w) = wanted.iter().find(|w| !m.contains(**w)) {
                    failures.push(format!("{case}: the message lacks `{w}`: {m}"));
                }
            }
        }
    }
    // --out the posterior's folder: refused before the calibration runs (the calibration file
    // is not even read, so none is needed here).
    let post = d.path().join("post");
    std::fs::write(
        d.path().join("ens-post.toml"),
        format!(
            "{head}{thr}\n[posterior]\ncsv = \"post/posterior.csv\"\ncalibration = \"calib.toml\"\n"
        ),
    )
    .unwrap();
    let o = run(&[
        "hazard",
        d.path().join("ens-post.toml").to_str().unwrap(),
        "--out",
        post.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    if o.status.success()
        || !(err.contains("folder of the posterior") && err.contains("a folder of their own"))
    {
        failures.push(format!(
            "--out the posterior's folder: not refused before calibrating:\n{err}"
        ));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n---\n"));
}

/// #38 item 14: `values = [50, 50]` in a [[percentile]] was taken (two identical maps); it is
/// refused naming the percentile and the fix.
#[test]
fn a_percentile_given_twice_is_refused() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("plane.toml"), common::PLANE_SCENE).unwrap();
    let p = d.path().join("ens.toml");
    std::fs::write(
        &p,
        "scene = \"plane.toml\"\nmembers = 4\nseed = 1\n[[input]]\nname = \"friction.mu\"\ndist = { dist = \"uniform\", min = 0.25, max = 0.35 }\n[[percentile]]\nfield = \"peak_depth_m\"\nvalues = [50, 90, 50]\n",
    )
    .unwrap();
    let e = granava::hazard::Ensemble::load(&p, None)
        .map(|_| ())
        .expect_err("a duplicate percentile is accepted")
        .to_string();
    assert!(
        e.contains("percentile[0]")
            && e.contains("50 is given twice")
            && e.contains("give each percentile once"),
        "{e}"
    );
}

#[test]
fn a_one_row_posterior_is_worth_one_draw_however_many_members_use_it() {
    let t = tempfile::tempdir().unwrap();
    let csv = t.path().join("posterior.csv");
    std::fs::write(
        &csv,
        "draw,chain,friction.mu,log_posterior\n0,0,0.25,-1.0\n",
    )
    .unwrap();
    let body = format!(
        "members = 6\nseed = 5\n[posterior]\ncsv = {:?}\n[[threshold]]\nfield = \"peak_speed_m_s\"\nvalues = [5.0]\n",
        s(&csv)
    );
    let ens = write_ensemble(t.path(), &body);
    let out = t.path().join("out");
    let o = run(&["hazard", s(&ens), "--out", s(&out)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("6 members but the posterior's draws are worth about 1 independent"),
        "{err}"
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    // n·E/(n + E) with n = 6 and E = 1.
    assert!(report.contains("n·E/(n + E) = 0.9"), "{report}");
}
