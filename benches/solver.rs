//! Solver throughput.
//!
//! (a) A thick layer (2 m) sliding on a 30° plane with Coulomb friction, fully wet, 256² cells:
//!     cell updates per second (cells × steps; a second-order step has two stages), first and
//!     second order, on 1 and 2 threads (local rayon pools).
//! (b) The whole avaKot run of `configs/avakot.toml` (real DEM, ~1330 steps).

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

criterion_group!(benches, wet_grid, avakot);
criterion_main!(benches);
