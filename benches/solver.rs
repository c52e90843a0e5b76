//! Solver throughput.
//!
//! (a) A thick layer (2 m) sliding on a 30° plane with Coulomb friction, fully wet, 256² cells:
//!     cell updates per second (cells × steps; a second-order step has two stages), first and
//!     second order, on 1 and 2 threads (local rayon pools).
//! (b) The whole avaKot run of `configs/avakot.toml` (real DEM, ~1330 steps).
//! (c) Work proportional to the flow: the same pile sliding down a 30° plane on a grid and on
//!     a grid of ten times its area (the flow covers the same cells, the steps are the same);
//!     the time per step of the larger grid as a multiple of the smaller's is printed first
//!     (best of 3), for the loop alone (first sample to last: the set-up over the whole grid
//!     comes before) and for the whole run, in the first runs of a grid in the process and
//!     once its memory is reused, then both run as criterion benchmarks.

use std::hint::black_box;
use std::path::Path;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use granava::physics::Friction;
use granava::scene::{Order, Scene};
use granava::solver::{Observer, RunOptions, SeriesRow, StopReason, run};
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

/// Wall-clock times of the run's samples: the first is taken after the set-up, before the
/// first step, the last after the last step, so between them lies the loop alone.
#[derive(Default)]
struct SampleClock(Vec<std::time::Instant>);

impl Observer for SampleClock {
    fn on_sample(&mut self, _row: &SeriesRow, _t_end_s: f64) {
        self.0.push(std::time::Instant::now());
    }
}

/// (loop, whole run) time per step, s: in the first runs of a grid, then with its memory reused.
type Regimes = [(f64, f64); 2];

fn grid_size(c: &mut Criterion) {
    // 200² and 632² cells: 10.0× the area around the same flow.
    let sizes = [200usize, 632];
    let opts = RunOptions::default();
    let p = pool(1);
    // One run of `sc`: its steps, the loop's time per step (first sample to last: the run
    // ends at t_end on a sample) and the whole run's.
    let once = |sc: &Scene| {
        let mut clock = SampleClock::default();
        let t0 = std::time::Instant::now();
        let o = p.install(|| run(sc, &opts, &mut clock).expect("run"));
        let whole = t0.elapsed().as_secs_f64();
        assert_eq!(o.stop_reason, StopReason::TEnd, "the pile runs to t_end");
        let looped = (clock.0[clock.0.len() - 1] - clock.0[0]).as_secs_f64();
        (o.steps, looped / o.steps as f64, whole / o.steps as f64)
    };
    // Best of 3 of (loop, whole) per step.
    let best = |sc: &Scene| {
        (0..3)
            .map(|_| once(sc))
            .fold((0, f64::INFINITY, f64::INFINITY), |a, b| {
                (b.0, a.1.min(b.1), a.2.min(b.2))
            })
    };
    // Per size, twice: the first runs of that grid in the process (its memory freshly mapped,
    // as in a single `granava run`), then three more (memory reused, as the members of an
    // ensemble or the evaluations of a calibration are).
    let per_step: Vec<(usize, usize, Regimes)> = sizes
        .iter()
        .map(|&n| {
            let sc = pile_on_plane(n, 20.0);
            let (steps, l1, w1) = best(&sc);
            let (_, l2, w2) = best(&sc);
            (n, steps, [(l1, w1), (l2, w2)])
        })
        .collect();
    println!("grid size (same pile on a 30° plane, Voellmy, second order, 1 thread, best of 3):");
    for (n, steps, r) in &per_step {
        println!(
            "  {n}² cells, {steps} steps, ms per step: first runs: the loop {:.3}, the whole run \
             {:.3}; memory reused: the loop {:.3}, the whole run {:.3}",
            r[0].0 * 1e3,
            r[0].1 * 1e3,
            r[1].0 * 1e3,
            r[1].1 * 1e3
        );
    }
    let (a, b) = (&per_step[0], &per_step[1]);
    println!(
        "  {}² / {}² ({:.1}× the area), time per step: first runs: the loop {:.2}×, the whole \
         run {:.2}×; memory reused: the loop {:.2}×, the whole run {:.2}×",
        b.0,
        a.0,
        (b.0 * b.0) as f64 / (a.0 * a.0) as f64,
        b.2[0].0 / a.2[0].0,
        b.2[0].1 / a.2[0].1,
        b.2[1].0 / a.2[1].0,
        b.2[1].1 / a.2[1].1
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
