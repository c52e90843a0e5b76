//! Solver throughput.
//!
//! (a) A thick layer (2 m) sliding on a 30° plane with Coulomb friction, fully wet, 256² cells:
//!     cell updates per second (cells × steps; a second-order step has two stages), first and
//!     second order, on 1 and 2 threads (local rayon pools).
//! (b) The whole avaKot run of `configs/avakot.toml` (real DEM, ~1330 steps).
//! (c) Work proportional to the flow: the same pile sliding down a 30° plane on a grid and on
//!     a grid of ten times its area (the flow covers the same cells, the steps are the same);
//!     the time per step of the larger grid as a multiple of the smaller's is printed first
//!     (best of 3), for the loop alone (the run less a run of one step: the set-up over the
//!     whole grid) and for the whole run, then both run as criterion benchmarks.

use std::hint::black_box;
use std::path::Path;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use granava::physics::Friction;
use granava::scene::{Order, Scene};
use granava::solver::{RunOptions, run};
use granava::terrain::{GridGeom, Raster};
use granava::verify::scene_on;

const N: usize = 256;
const CELL_M: f64 = 5.0;

/// A 2 m layer over the whole 30° plane (descending with x), Coulomb μ = 0.3.
fn sliding_layer(order: Order, t_end_s: f64) -> Scene {
    let geom = GridGeom::new(N, N, 0.0, 0.0, CELL_M);
    let slope = 30f64.to_radians().tan();
    let mut dem = Raster::filled(geom, 0.0);
    for j in 0..N {
        for i in 0..N {
            let x = (i as f64 + 0.5) * CELL_M;
            dem.set(i, j, 2000.0 - slope * x);
        }
    }
    let release = vec![2.0; N * N];
    scene_on(dem, release, Friction::Coulomb { mu: 0.3 }, order, t_end_s)
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("rayon pool")
}

fn wet_grid(c: &mut Criterion) {
    let mut g = c.benchmark_group("wet_plane_256");
    g.sample_size(20);
    for (name, order) in [("first", Order::First), ("second", Order::Second)] {
        let sc = sliding_layer(order, 10.0);
        let opts = RunOptions::default();
        // The step count is fixed by the scene; one run tells it.
        let steps = run(&sc, &opts, &mut ()).expect("run").steps as u64;
        g.throughput(Throughput::Elements((N * N) as u64 * steps));
        for threads in [1usize, 2] {
            let p = pool(threads);
            g.bench_with_input(
                BenchmarkId::new(name, format!("{threads}t")),
                &sc,
                |b, sc| {
                    b.iter(|| p.install(|| black_box(run(sc, &opts, &mut ()).expect("run"))));
                },
            );
        }
    }
    g.finish();
}

/// A 200 m × 200 m pile, 3 m thick, near the top of a 30° plane of `n`² cells of 5 m, Voellmy,
/// second order, 20 s: the flow covers a few thousand cells whatever the grid's size.
fn pile_on_plane(n: usize, t_end_s: f64) -> Scene {
    let geom = GridGeom::new(n, n, 0.0, 0.0, CELL_M);
    let slope = 30f64.to_radians().tan();
    let mut dem = Raster::filled(geom.clone(), 0.0);
    let mut release = vec![0.0; n * n];
    let (j0, i0) = (n / 2 - 20, 10);
    for j in 0..n {
        for i in 0..n {
            let x = (i as f64 + 0.5) * CELL_M;
            dem.set(i, j, 4000.0 - slope * x);
            if (i0..i0 + 40).contains(&i) && (j0..j0 + 40).contains(&j) {
                release[geom.idx(i, j)] = 3.0;
            }
        }
    }
    let voellmy = Friction::Voellmy {
        mu: 0.155,
        xi: 1000.0,
    };
    scene_on(dem, release, voellmy, Order::Second, t_end_s)
}

fn grid_size(c: &mut Criterion) {
    // 200² and 632² cells: 10.0× the area around the same flow.
    let sizes = [200usize, 632];
    let opts = RunOptions::default();
    let p = pool(1);
    // Best of 3 wall times (s) of a run of `sc`, and its steps.
    let best = |sc: &Scene| {
        (0..3)
            .map(|_| {
                let t0 = std::time::Instant::now();
                let o = p.install(|| run(sc, &opts, &mut ()).expect("run"));
                (o.steps, t0.elapsed().as_secs_f64())
            })
            .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a })
    };
    // Per size: the steps, the whole run's time per step, and the set-up (a run of one step:
    // arrays and metric over the whole grid, the outcome's rasters) and the loop's time per
    // step without it.
    let per_step: Vec<(usize, usize, f64, f64, f64)> = sizes
        .iter()
        .map(|&n| {
            let (steps, whole) = best(&pile_on_plane(n, 20.0));
            let (one, setup) = best(&pile_on_plane(n, 1e-3));
            assert_eq!(one, 1, "a run to 1 ms is one step");
            let looped = (whole - setup) / (steps - 1) as f64;
            (n, steps, whole / steps as f64, setup, looped)
        })
        .collect();
    println!("grid size (same pile on a 30° plane, Voellmy, second order, 1 thread, best of 3):");
    for (n, steps, whole, setup, looped) in &per_step {
        println!(
            "  {n}² cells: {steps} steps, {:.3} ms per step for the whole run, set-up {:.1} ms, \
             the loop {:.3} ms per step",
            whole * 1e3,
            setup * 1e3,
            looped * 1e3
        );
    }
    let (a, b) = (&per_step[0], &per_step[1]);
    println!(
        "  {}² / {}² ({:.1}× the area): {:.2}× the time per step in the loop, {:.2}× for the \
         whole run",
        b.0,
        a.0,
        (b.0 * b.0) as f64 / (a.0 * a.0) as f64,
        b.4 / a.4,
        b.2 / a.2
    );
    let mut g = c.benchmark_group("grid_size");
    g.sample_size(10);
    for (n, steps, ..) in per_step {
        let sc = pile_on_plane(n, 20.0);
        g.throughput(Throughput::Elements(steps as u64));
        g.bench_function(BenchmarkId::new("pile", format!("{n}x{n}")), |b| {
            b.iter(|| p.install(|| black_box(run(&sc, &opts, &mut ()).expect("run"))));
        });
    }
    g.finish();
}

fn avakot(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/avakot.toml");
    let (_, sc) = granava::config::load_scene(&path, &[]).expect("configs/avakot.toml");
    let opts = RunOptions::default();
    let mut g = c.benchmark_group("avakot");
    g.sample_size(10);
    for threads in [1usize, 2] {
        let p = pool(threads);
        g.bench_function(BenchmarkId::new("run", format!("{threads}t")), |b| {
            b.iter(|| p.install(|| black_box(run(&sc, &opts, &mut ()).expect("run"))));
        });
    }
    g.finish();
}

criterion_group!(benches, wet_grid, avakot, grid_size);
criterion_main!(benches);
