//! `granava verify --quick`: the closed-form suite through the binary, as a user runs it.

use std::collections::BTreeMap;
use std::process::Command;

/// (case, order) → [(resolution, rel. L2 error of h)].
type Ladders = BTreeMap<(String, String), Vec<(f64, Option<f64>)>>;

const HEADER: &str = "case,resolution_m,order,precision,wall_time_s,cells,steps,h_rel_l1,h_rel_l2,h_rel_linf,hu_rel_l1,hu_rel_l2,hu_rel_linf,front_error_m,mass_error,speed_rel_error,max_speed_m_s";

#[test]
fn verify_quick_writes_csv_chart_and_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v");
    let res = Command::new(env!("CARGO_BIN_EXE_granava"))
        .args(["-q", "verify", "--quick", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&res.stdout);
    assert!(
        res.status.success(),
        "verify failed: {stdout}\n{}",
        String::from_utf8_lossy(&res.stderr)
    );
    // Both targets are reported with a verdict.
    assert_eq!(
        stdout
            .lines()
            .filter(|l| l.starts_with("PASS") || l.starts_with("MISS"))
            .count(),
        2,
        "{stdout}"
    );

    let csv = std::fs::read_to_string(out.join("verify.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some(HEADER));
    let cols: Vec<&str> = HEADER.split(',').collect();
    let col = |name: &str| cols.iter().position(|c| *c == name).unwrap();
    let mut seen = Ladders::new();
    let mut n = 0;
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), cols.len(), "{l}");
        assert_eq!(f[col("precision")], "f64");
        let num = |name: &str| -> Option<f64> {
            let s = f[col(name)];
            (!s.is_empty()).then(|| s.parse::<f64>().unwrap())
        };
        // Every error present is finite; wall time and mass error always present.
        for name in &cols[4..] {
            if let Some(v) = num(name) {
                assert!(v.is_finite(), "{name} = {v} in {l}");
            }
        }
        assert!(num("wall_time_s").unwrap() > 0.0);
        assert!(num("mass_error").unwrap() < 1e-12, "{l}");
        seen.entry((f[0].to_string(), f[2].to_string()))
            .or_default()
            .push((num("resolution_m").unwrap(), num("h_rel_l2")));
        n += 1;
    }
    // One row per (case, resolution, order): six cases × two orders × two resolutions.
    let cases = [
        "dam_break",
        "cap_1d",
        "cap_2d",
        "sliding_block",
        "lake_at_rest",
        "uniform_flow",
    ];
    assert_eq!(n, cases.len() * 2 * 2, "{csv}");
    for c in cases {
        for o in ["first", "second"] {
            let rows = &seen[&(c.to_string(), o.to_string())];
            assert_eq!(rows.len(), 2, "{c} {o}");
            assert!(rows[0].0 != rows[1].0, "{c} {o}: resolutions repeat");
        }
    }
    // The dam break converges at second order: the finer grid has the smaller error.
    let mut db = seen[&("dam_break".to_string(), "second".to_string())].clone();
    db.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (coarse, fine) = (db[0].1.unwrap(), db[1].1.unwrap());
    assert!(fine < coarse, "dam break second order: {db:?}");

    let png = std::fs::read(out.join("speed_accuracy.png")).unwrap();
    assert!(png.len() > 5_000 && &png[1..4] == b"PNG");
    let md = std::fs::read_to_string(out.join("verify.md")).unwrap();
    assert!(
        md.contains("## Targets") && md.contains("dam_break"),
        "{md}"
    );
}

/// `verify.csv`'s rows as (case, resolution, order, precision) → the columns after the wall
/// time, as written.
fn rows_of(csv: &str) -> BTreeMap<(String, String, String, String), Vec<String>> {
    csv.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let key = (f[0].into(), f[1].into(), f[2].into(), f[3].into());
            (key, f[5..].iter().map(|s| s.to_string()).collect())
        })
        .collect()
}

fn verify(args: &[&str]) -> (String, std::path::PathBuf, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v");
    let res = Command::new(env!("CARGO_BIN_EXE_granava"))
        .args(["-q", "verify", "--quick"])
        .args(args)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&res.stdout).to_string();
    assert!(
        res.status.success(),
        "verify failed: {stdout}\n{}",
        String::from_utf8_lossy(&res.stderr)
    );
    (stdout, out, dir)
}

/// `--f32-study`: every configuration again with the state held in f32. The f64 rows are those
/// of the suite without it, to the last digit; the f32 rows differ from their twins by what
/// f32 round-off can do; verify.md sets them against the 1 % rule.
#[test]
fn verify_f32_study_sets_the_f32_state_against_f64() {
    let (_, plain, _d1) = verify(&[]);
    let (stdout, study, _d2) = verify(&["--f32-study"]);
    let plain = rows_of(&std::fs::read_to_string(plain.join("verify.csv")).unwrap());
    let study = rows_of(&std::fs::read_to_string(study.join("verify.csv")).unwrap());
    assert_eq!(study.len(), 2 * plain.len());
    let cols: Vec<&str> = HEADER.split(',').skip(5).collect();
    let col = |name: &str| cols.iter().position(|c| *c == name).unwrap();
    let num = |v: &[String], name: &str| v[col(name)].parse::<f64>().ok();
    for ((case, dx, order, precision), v) in &study {
        if precision == "f64" {
            let key = (case.clone(), dx.clone(), order.clone(), precision.clone());
            assert_eq!(
                Some(v),
                plain.get(&key),
                "{key:?}: f64 changed by the study"
            );
            continue;
        }
        assert_eq!(precision, "f32");
        let twin = &study[&(case.clone(), dx.clone(), order.clone(), "f64".to_string())];
        match case.as_str() {
            // An f32 value is off by at most 2⁻²⁴ of itself; some three hundred such roundings
            // of the state (three stores a step, ~100 steps) move an error of a few percent by
            // well under 10⁻³ of itself.
            "dam_break" | "cap_1d" | "cap_2d" => {
                let (e64, e32) = (num(twin, "h_rel_l2").unwrap(), num(v, "h_rel_l2").unwrap());
                assert!(
                    (e32 - e64).abs() <= 1e-3 * e64,
                    "{case} {dx} {order}: {e64} {e32}"
                );
            }
            // Round-off in f64 (≤ 1e-15); the f32 state rounds the initial depths alone by
            // about 2⁻²⁴/√3 of themselves, so its error cannot be below 1e-9.
            "lake_at_rest" => {
                let (e64, e32) = (num(twin, "h_rel_l2").unwrap(), num(v, "h_rel_l2").unwrap());
                assert!(
                    e64 < 1e-15 && e32 > 1e-9,
                    "{case} {dx} {order}: {e64} {e32}"
                );
            }
            _ => {}
        }
    }
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("MISS  f32 state, lake_at_rest rel. L2 of h")),
        "{stdout}"
    );
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("PASS  f32 state, dam_break rel. L2 of h")),
        "{stdout}"
    );
    let md = std::fs::read_to_string(_d2.path().join("v/verify.md")).unwrap();
    assert!(
        md.contains("## f32 state against f64") && md.contains("an f32 state is not kept"),
        "{md}"
    );
}
