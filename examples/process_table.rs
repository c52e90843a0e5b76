//! The tables of docs/granular-model.md "Curvature and the live metric" and "What each process
//! costs and changes": runout, final volume, peak speed, max c1 and wall time of the scenes as
//! shipped with `numerics.curvature` and `numerics.live_metric` on and off, and of the two
//! paper cases under four friction laws with each process switched.
//!
//! `cargo run --release --example process_table [curvature|laws|all] [REPEATS]` (default all,
//! 1): one thread (as `granava --threads 1`), the best wall time of REPEATS runs; prints
//! markdown tables. Coulomb and Voellmy take avaKot's parameters (μ = 0.155, ξ = 1000 m/s²,
//! configs/avakot.toml), since the paper gives none for them; the granular law the paper's.

use std::path::Path;
use std::time::Instant;

use granava::config::load_scene;
use granava::measure::{affected_mask, runout_m};
use granava::physics::Friction;
use granava::physics::granular::ResistanceForm;
use granava::scene::Scene;
use granava::solver::{Outcome, RunOptions, run};

/// One run: the outcome and the best wall time of `repeats`.
fn timed(sc: &Scene, repeats: usize) -> (Outcome, f64) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..repeats.max(1) {
        let t0 = Instant::now();
        let o = run(sc, &RunOptions::default(), &mut ()).expect("the run completes");
        best = best.min(t0.elapsed().as_secs_f64());
        out = Some(o);
    }
    (out.expect("one run"), best)
}

/// A table row: runout (1 kPa, along the thalweg), final volume, peak speed, max c1, wall.
fn row(label: &str, sc: &Scene, repeats: usize) -> String {
    let (out, wall) = timed(sc, repeats);
    let runout = runout_m(sc, &affected_mask(&out, 1.0)).unwrap_or(f64::NAN);
    let volume = out.budget.flowing_m3 + out.budget.deposited_m3;
    format!(
        "| {label} | {runout:.0} | {volume:.3e} | {:.1} | {:.3} | {wall:.2} |",
        out.max_speed_m_s, out.max_c1
    )
}

fn load(name: &str) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(name);
    load_scene(&path, &[])
        .unwrap_or_else(|e| panic!("{name}: {e}"))
        .1
}

const HEAD: &str = "| case | variant | runout (m) | final volume (m³) | peak speed (m/s) | max c1 | wall (s) |\n|---|---|---|---|---|---|---|";

fn curvature_table(repeats: usize) {
    println!("{HEAD}");
    for name in ["gongen-dry.toml", "shirouma-wet.toml", "avakot.toml"] {
        let base = load(name);
        for (curv, live) in [(false, false), (true, false), (false, true), (true, true)] {
            let mut sc = base.clone();
            sc.numerics.curvature = curv;
            sc.numerics.live_metric = live;
            let label = format!(
                "{} | curvature {}, live metric {}",
                name.trim_end_matches(".toml"),
                if curv { "on" } else { "off" },
                if live { "on" } else { "off" }
            );
            println!("{}", row(&label, &sc, repeats));
        }
    }
}

fn laws_table(repeats: usize) {
    println!("{HEAD}");
    for name in ["gongen-dry.toml", "shirouma-wet.toml"] {
        let base = load(name);
        let Friction::Granular(g) = &base.friction else {
            panic!("{name}: the paper cases use the granular law")
        };
        let mut regularised = g.params.clone();
        regularised.form = ResistanceForm::Regularised;
        let mut paper = g.params.clone();
        paper.form = ResistanceForm::Paper;
        let laws = [
            ("Coulomb", Friction::Coulomb { mu: 0.155 }),
            (
                "Voellmy",
                Friction::Voellmy {
                    mu: 0.155,
                    xi: 1000.0,
                },
            ),
            (
                "granular-regularised",
                Friction::Granular(Box::new(regularised.into())),
            ),
            ("granular-paper", Friction::Granular(Box::new(paper.into()))),
        ];
        let case = name.trim_end_matches(".toml");
        for (law, friction) in laws {
            let granular = matches!(friction, Friction::Granular(_));
            let mut sc = base.clone();
            sc.friction = friction;
            // Every process on: deposition is on by default only with the granular law.
            sc.deposition.enabled = Some(true);
            let mut variants: Vec<(&str, Scene)> = vec![("all on", sc.clone())];
            if granular {
                let mut v = sc.clone();
                v.snow.flocculation = false;
                variants.push(("no flocculation", v));
            }
            let mut v = sc.clone();
            v.erosion.enabled = false;
            variants.push(("no erosion", v));
            let mut v = sc.clone();
            v.deposition.enabled = Some(false);
            variants.push(("no deposition", v));
            let mut v = sc.clone();
            v.numerics.curvature = true;
            variants.push(("+ curvature", v));
            let mut v = sc.clone();
            v.numerics.live_metric = true;
            variants.push(("+ live metric", v));
            for (what, v) in variants {
                println!("{}", row(&format!("{case} | {law}, {what}"), &v, repeats));
            }
        }
    }
}

fn main() {
    let which = std::env::args().nth(1).unwrap_or_else(|| "all".into());
    let repeats: usize = std::env::args()
        .nth(2)
        .map(|s| s.parse().expect("REPEATS is a count"))
        .unwrap_or(1);
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global()
        .expect("one thread, as granava --threads 1");
    if which == "curvature" || which == "all" {
        curvature_table(repeats);
    }
    if which == "laws" || which == "all" {
        laws_table(repeats);
    }
}
