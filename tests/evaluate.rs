//! `granava evaluate`: the ROC curve and AUROC of a probability map against an observed
//! outline (`metrics::roc`), checked against closed forms and pair-by-pair counts, its
//! bootstrap interval (seeded, independent of the thread count, narrowing as N grows), and
//! the command end to end on a tiny ensemble of the inclined plane with a twin of it as site.

use crate::common;

use common::{granava, read_csv, root};
use granava::metrics::roc::{self, LevelCounts};
use granava::terrain::{GridGeom, Raster};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::process::Output;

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

/// AUROC counted pair by pair: P(p₊ > p₋) + ½ P(p₊ = p₋), independent of the curve.
fn mann_whitney(p: &[f64], obs: &[bool]) -> f64 {
    let pos: Vec<f64> = p.iter().zip(obs).filter(|x| *x.1).map(|x| *x.0).collect();
    let neg: Vec<f64> = p.iter().zip(obs).filter(|x| !*x.1).map(|x| *x.0).collect();
    let mut score = 0.0;
    for a in &pos {
        for b in &neg {
            score += if a > b {
                1.0
            } else if a == b {
                0.5
            } else {
                0.0
            };
        }
    }
    score / (pos.len() * neg.len()) as f64
}

/// Cell centres of an n × n grid of 1 m cells, the origin at its middle.
fn centres(n: usize) -> Vec<(f64, f64)> {
    let h = n as f64 / 2.0;
    (0..n * n)
        .map(|c| ((c % n) as f64 + 0.5 - h, (c / n) as f64 + 0.5 - h))
        .collect()
}

fn score(p: &[f64], obs: &[bool], n: u64) -> (LevelCounts, f64) {
    let c = LevelCounts::from_map(p, obs, &vec![true; p.len()], n).unwrap();
    let a = roc::auroc(&roc::roc_curve(&c));
    (c, a)
}

#[test]
fn rings_around_the_observed_disc_give_the_closed_form() {
    // p = 1 inside r < 6, 1/2 for 6 ≤ r < 14, 0 beyond; the outline a disc of radius 10.
    // Positives: n₁ at 1, n₂ at ½; negatives: m₂ at ½, m₃ at 0. Every pair is ordered
    // except (½, ½): AUROC = (n₁(m₂ + m₃) + n₂ m₃ + ½ n₂ m₂) / ((n₁ + n₂)(m₂ + m₃)).
    let xy = centres(40);
    let r: Vec<f64> = xy.iter().map(|(x, y)| x.hypot(*y)).collect();
    let p: Vec<f64> = r
        .iter()
        .map(|r| {
            if *r < 6.0 {
                1.0
            } else if *r < 14.0 {
                0.5
            } else {
                0.0
            }
        })
        .collect();
    let obs: Vec<bool> = r.iter().map(|r| *r < 10.0).collect();
    let count = |f: &dyn Fn(f64) -> bool| r.iter().filter(|r| f(**r)).count() as f64;
    let n1 = count(&|r| r < 6.0);
    let n2 = count(&|r| (6.0..10.0).contains(&r));
    let m2 = count(&|r| (10.0..14.0).contains(&r));
    let m3 = count(&|r| r >= 14.0);
    let expected = (n1 * (m2 + m3) + n2 * m3 + 0.5 * n2 * m2) / ((n1 + n2) * (m2 + m3));
    let (_, a) = score(&p, &obs, 2);
    assert!((a - expected).abs() < 1e-12, "{a} against {expected}");
    assert!(a > 0.8 && a < 0.99, "{a}");
}

#[test]
fn a_map_falling_with_distance_from_a_shifted_centre_matches_the_pair_count() {
    // p = k/N falling with the distance from (4, −3) m, the outline a disc of radius 9 m
    // around the origin: not separable, so every level counts.
    let n = 20u64;
    let xy = centres(36);
    let p: Vec<f64> = xy
        .iter()
        .map(|(x, y)| {
            let d = (x - 4.0).hypot(y + 3.0);
            (n as f64 * (-d / 8.0).exp()).round() / n as f64
        })
        .collect();
    let obs: Vec<bool> = xy.iter().map(|(x, y)| x.hypot(*y) < 9.0).collect();
    let (c, a) = score(&p, &obs, n);
    let mw = mann_whitney(&p, &obs);
    assert!((a - mw).abs() < 1e-12, "trapezoid {a}, pair count {mw}");
    assert!(a > 0.7 && a < 0.99, "{a}");
    // The curve rises from its top threshold to (1, 1) at the lowest level present.
    let pts = roc::roc_curve(&c);
    assert!(
        pts.windows(2).all(|w| w[0].threshold > w[1].threshold
            && w[0].tpr <= w[1].tpr
            && w[0].fpr <= w[1].fpr)
    );
    let last = pts.last().unwrap();
    assert_eq!((last.tpr, last.fpr), (1.0, 1.0));
}

#[test]
fn a_map_that_is_one_exactly_on_the_outline_scores_one_and_a_random_map_a_half() {
    let xy = centres(50);
    let obs: Vec<bool> = xy.iter().map(|(x, y)| x.hypot(*y) < 12.0).collect();
    let perfect: Vec<f64> = obs.iter().map(|o| if *o { 1.0 } else { 0.0 }).collect();
    let (c, a) = score(&perfect, &obs, 10);
    assert_eq!(a, 1.0);
    // Levels 0 and N redraw to themselves: no Monte Carlo error at all.
    let band = roc::bootstrap(&c, &roc::roc_curve(&c), 200, 1).unwrap();
    assert_eq!(band.auroc, (1.0, 1.0));
    // Counts k ~ Binomial(20, ½) drawn regardless of the outline.
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let random: Vec<f64> = obs
        .iter()
        .map(|_| (0..20).filter(|_| rng.random::<bool>()).count() as f64 / 20.0)
        .collect();
    let (c, a) = score(&random, &obs, 20);
    assert!((a - 0.5).abs() < 0.03, "{a}");
    let band = roc::bootstrap(&c, &roc::roc_curve(&c), 200, 1).unwrap();
    assert!(
        band.auroc.0 <= a && a <= band.auroc.1,
        "{a} outside {:?}",
        band.auroc
    );
    // The opposite map ranks every observed cell last.
    let inverse: Vec<f64> = perfect.iter().map(|v| 1.0 - v).collect();
    assert_eq!(score(&inverse, &obs, 10).1, 0.0);
}

#[test]
fn the_interval_narrows_as_the_members_grow_and_depends_only_on_the_seed() {
    // One smooth field p(x, y), estimated by counts from N members: k ~ Binomial(N, p) per
    // cell (the Monte Carlo error the interval is about), for N = 10, 100, 1000.
    let xy = centres(60);
    let truth: Vec<f64> = xy
        .iter()
        .map(|(x, y)| 1.0 / (1.0 + ((x.hypot(*y) - 15.0) / 4.0).exp()))
        .collect();
    let obs: Vec<bool> = xy.iter().map(|(x, y)| (x - 2.0).hypot(*y) < 15.0).collect();
    let mut widths = Vec::new();
    for n in [10u64, 100, 1000] {
        let mut rng = rand::rngs::StdRng::seed_from_u64(n);
        let p: Vec<f64> = truth
            .iter()
            .map(|t| {
                let b = rand_distr::Binomial::new(n, *t).unwrap();
                rand_distr::Distribution::sample(&b, &mut rng) as f64 / n as f64
            })
            .collect();
        let (c, a) = score(&p, &obs, n);
        let pts = roc::roc_curve(&c);
        let band = roc::bootstrap(&c, &pts, 300, 7).unwrap();
        assert!(
            band.auroc.0 <= a && a <= band.auroc.1,
            "N {n}: {a} outside {:?}",
            band.auroc
        );
        assert_eq!(band.tpr.len(), pts.len());
        for (pt, (t, f)) in pts.iter().zip(band.tpr.iter().zip(&band.fpr)) {
            assert!(
                t.0 <= pt.tpr + 1e-12 && pt.tpr <= t.1 + 1e-12,
                "N {n}: tpr {pt:?} {t:?}"
            );
            assert!(
                f.0 <= pt.fpr + 1e-12 && pt.fpr <= f.1 + 1e-12,
                "N {n}: fpr {pt:?} {f:?}"
            );
        }
        widths.push(band.auroc.1 - band.auroc.0);
        // The same seed gives the same band, in a pool of one thread or three; another
        // seed a different one.
        let in_pool = |t: usize, seed: u64| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| roc::bootstrap(&c, &pts, 300, seed).unwrap())
        };
        assert_eq!(in_pool(1, 7), band);
        assert_eq!(in_pool(3, 7), band);
        assert_ne!(in_pool(2, 8).auroc, band.auroc);
    }
    assert!(
        widths[0] > 2.0 * widths[1] && widths[1] > 2.0 * widths[2],
        "widths for N = 10, 100, 1000: {widths:?}"
    );
}

#[test]
fn values_that_are_not_levels_and_one_class_domains_are_refused() {
    let obs = [true, false, false];
    let all = [true; 3];
    let e = LevelCounts::from_map(&[0.5, 0.3, 0.0], &obs, &all, 4).unwrap_err();
    assert!(
        e.to_string().contains("cell 1") && e.to_string().contains("0.3"),
        "{e}"
    );
    let e = LevelCounts::from_map(&[1.5, 0.0, 0.0], &obs, &all, 2).unwrap_err();
    assert!(e.to_string().contains("1.5"), "{e}");
    let c = LevelCounts::from_map(&[1.0, 0.0, 0.5], &[true; 3], &all, 2).unwrap();
    assert!(
        c.check_classes()
            .unwrap_err()
            .to_string()
            .contains("0 observed-unaffected")
    );
    assert!(LevelCounts::from_map(&[0.0], &[true], &[true], 0).is_err());
    assert!(LevelCounts::from_map(&[0.0], &[true, false], &[true], 1).is_err());
}

// ------------------------------------------------------------------------------------------
// The command
// ------------------------------------------------------------------------------------------

/// A twin site of the inclined plane (its outline: peak pressure > 1 kPa of the scene's
/// own parameters) in `dir/site`.
fn plane_site(dir: &Path) -> PathBuf {
    let site = dir.join("site");
    ok(&[
        "observe",
        s(&root().join("configs/inclined-plane.toml")),
        "--out",
        s(&site),
    ]);
    site.join("site.toml")
}

/// `map` written as an ESRI ASCII grid on `geom` (optionally with a `.prj`).
fn write_map(path: &Path, geom: &GridGeom, data: Vec<f64>) -> PathBuf {
    let r = Raster {
        geom: geom.clone(),
        data,
    };
    granava::io::write_raster(path, &r, granava::io::RasterFormat::Ascii).unwrap();
    path.to_path_buf()
}

#[test]
fn an_ensemble_of_the_inclined_plane_is_scored_against_its_twin() {
    let d = tempfile::tempdir().unwrap();
    let site = plane_site(d.path());
    let ens = d.path().join("ens.toml");
    let text = std::fs::read_to_string(root().join("configs/hazard-test.toml"))
        .unwrap()
        .replace(
            "\"inclined-plane.toml\"",
            &format!("{:?}", s(&root().join("configs/inclined-plane.toml"))),
        );
    std::fs::write(&ens, text).unwrap();
    let haz = d.path().join("hazard");
    ok(&["hazard", s(&ens), "--members", "10", "--out", s(&haz)]);
    let map = haz.join("prob_peak_pressure_kpa_gt_1.tif");
    let out = d.path().join("eval");
    let args = [
        "evaluate",
        s(&map),
        s(&site),
        "--out",
        s(&out),
        "--replicates",
        "200",
    ];
    let stdout = ok(&args);
    assert!(
        stdout.contains("AUROC") && stdout.contains("90 % interval"),
        "{stdout}"
    );
    assert!(stdout.contains("N = 10 members"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("evaluate.json")).unwrap()).unwrap();
    let auroc = json["auroc"].as_f64().unwrap();
    let (lo, hi) = (
        json["auroc_q05"].as_f64().unwrap(),
        json["auroc_q95"].as_f64().unwrap(),
    );
    assert!(
        auroc > 0.9 && lo <= auroc && auroc <= hi && hi <= 1.0,
        "{json}"
    );
    assert_eq!(json["members"], 10);
    assert_eq!(json["replicates"], 200);
    assert!(json["domain"].as_str().unwrap().contains("valid"));
    let cells = json["observed_affected_cells"].as_u64().unwrap();
    assert!(cells > 100, "{json}");
    // The curve against an independent count on the map and the outline as read back.
    let (head, rows) = read_csv(&out.join("roc.csv"));
    assert_eq!(
        head,
        [
            "threshold",
            "level_k",
            "tpr",
            "fpr",
            "tpr_q05",
            "tpr_q95",
            "fpr_q05",
            "fpr_q95"
        ]
    );
    assert!(rows.len() >= 2 && rows.len() <= 11, "{rows:?}");
    let p = granava::io::read_raster(&map).unwrap();
    let sitefile = granava::site::Site::load(&site).unwrap();
    let obs = granava::terrain::rasterize(&p.geom, sitefile.affected.as_ref().unwrap());
    let valid: Vec<(f64, bool)> = p
        .data
        .iter()
        .zip(&obs)
        .filter(|x| x.0.is_finite())
        .map(|(a, b)| (*a, *b))
        .collect();
    let (pv, ov): (Vec<f64>, Vec<bool>) = valid.into_iter().unzip();
    assert_eq!(ov.iter().filter(|o| **o).count() as u64, cells);
    assert!((auroc - mann_whitney(&pv, &ov)).abs() < 1e-9);
    for manifest_file in ["roc.csv", "roc.png", "evaluate.json"] {
        let m = std::fs::read_to_string(out.join("manifest.json")).unwrap();
        assert!(
            m.contains(manifest_file) && m.contains("\"evaluate\""),
            "{m}"
        );
    }
    assert!(std::fs::metadata(out.join("roc.png")).unwrap().len() > 5000);
    // Rerun into its own folder with another thread count: the same files.
    let csv = std::fs::read(out.join("roc.csv")).unwrap();
    let o = granava()
        .args(["--quiet", "--threads", "1"])
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(out.join("roc.csv")).unwrap(), csv);
    // The hazard folder is another command's and holds the map: no place for the results,
    // even with --force.
    let e = fails(&["evaluate", s(&map), s(&site), "--out", s(&haz)]);
    assert!(e.contains("holds the results of `granava hazard`"), "{e}");
    let e = fails(&["--force", "evaluate", s(&map), s(&site), "--out", s(&haz)]);
    assert!(e.contains("an input of this command"), "{e}");
    assert!(haz.join("members.csv").is_file() && map.is_file());
}

#[test]
fn a_map_that_is_the_outline_scores_one_with_no_interval() {
    let d = tempfile::tempdir().unwrap();
    let site = plane_site(d.path());
    let st = granava::site::Site::load(&site).unwrap();
    let obs = st.affected_mask().unwrap();
    let map = write_map(
        &d.path().join("perfect.asc"),
        &st.geom,
        obs.iter().map(|o| if *o { 1.0 } else { 0.0 }).collect(),
    );
    let out = d.path().join("eval");
    // No members.csv beside it: N must be given.
    let e = fails(&["evaluate", s(&map), s(&site), "--out", s(&out)]);
    assert!(e.contains("members.csv") && e.contains("--members"), "{e}");
    let stdout = ok(&[
        "evaluate",
        s(&map),
        s(&site),
        "--out",
        s(&out),
        "--members",
        "4",
    ]);
    assert!(
        stdout.contains("AUROC 1.0000 (90 % interval 1.0000 to 1.0000)"),
        "{stdout}"
    );
    // A value that is not k/N for the N given names the map and the flag.
    let mut half = obs
        .iter()
        .map(|o| if *o { 1.0 } else { 0.0 })
        .collect::<Vec<_>>();
    half[0] = 0.5;
    let map3 = write_map(&d.path().join("half.asc"), &st.geom, half);
    let e = fails(&[
        "evaluate",
        s(&map3),
        s(&site),
        "--out",
        s(&out),
        "--members",
        "3",
    ]);
    assert!(
        e.contains("half.asc") && e.contains("--members") && e.contains("k/3"),
        "{e}"
    );
}

#[test]
fn bad_maps_and_sites_are_refused_with_the_file_and_the_key() {
    let d = tempfile::tempdir().unwrap();
    let site = plane_site(d.path());
    let st = granava::site::Site::load(&site).unwrap();
    let out = d.path().join("eval");
    let eval = |map: &Path, site: &Path| {
        fails(&[
            "evaluate",
            s(map),
            s(site),
            "--out",
            s(&out),
            "--members",
            "2",
        ])
    };
    // All NODATA.
    let empty = write_map(
        &d.path().join("empty.asc"),
        &st.geom,
        vec![f64::NAN; st.geom.len()],
    );
    let e = eval(&empty, &site);
    assert!(
        e.contains("empty.asc") && e.contains("no valid cells"),
        "{e}"
    );
    // A grid 10 km away: the outline covers none of its cells.
    let far = GridGeom {
        x_min: st.geom.x_min + 10_000.0,
        ..st.geom.clone()
    };
    let away = write_map(&d.path().join("away.asc"), &far, vec![0.5; far.len()]);
    let e = eval(&away, &site);
    assert!(
        e.contains("site.toml") && e.contains("`affected`") && e.contains("no cell"),
        "{e}"
    );
    // A site without an outline.
    let bare = d.path().join("bare.toml");
    std::fs::write(
        &bare,
        format!(
            "name = \"volume only\"\nscene = {:?}\ndeposit_volume = {{ value_m3 = 1000.0, sigma_m3 = 0.0 }}\n",
            s(&root().join("configs/inclined-plane.toml"))
        ),
    )
    .unwrap();
    let ok_map = write_map(&d.path().join("ok.asc"), &st.geom, vec![0.5; st.geom.len()]);
    let e = eval(&ok_map, &bare);
    assert!(e.contains("bare.toml") && e.contains("`affected`"), "{e}");
    // A map in another CRS than the site's DEM (avaKot, MGI Austria Lambert).
    let kot = root().join("observations/avakot-twin/site.toml");
    let utm = d.path().join("utm.asc");
    write_map(&utm, &st.geom, vec![0.5; st.geom.len()]);
    std::fs::write(d.path().join("utm.prj"), UTM32N).unwrap();
    let e = eval(&utm, &kot);
    assert!(
        e.contains("CRS") && e.contains("`scene`") && e.contains("utm.asc"),
        "{e}"
    );
}

const UTM32N: &str = r#"PROJCS["WGS_1984_UTM_Zone_32N",GEOGCS["GCS_WGS_1984",DATUM["D_WGS_1984",SPHEROID["WGS_1984",6378137.0,298.257223563]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],PARAMETER["False_Easting",500000.0],PARAMETER["False_Northing",0.0],PARAMETER["Central_Meridian",9.0],PARAMETER["Scale_Factor",0.9996],PARAMETER["Latitude_Of_Origin",0.0],UNIT["Meter",1.0]]"#;
