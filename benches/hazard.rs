//! Ensemble throughput.
//!
//! (a) Accumulating one avaKot member into the per-cell counters (`Accum::add`): the cost an
//!     ensemble adds to each simulation, for the thresholds and histograms of
//!     `configs/hazard-avakot.toml`.
//! (b) The whole `configs/hazard-test.toml` ensemble (12 inclined-plane members) through
//!     `hazard::run::run`: members per second with the runner's scheduling, checkpoints and
//!     accumulation included.
//! (c) The scene of one calibration evaluation or ensemble member (`SceneBase::variant`) on
//!     the main job's scene, `configs/avakot-granular.toml`: with a physics value changed
//!     (`friction.phi_prime`: the base's arrays reused) and with the release thickness changed
//!     (`release.thickness_m`: the release rebuilt on the base's DEM). The per-run overhead the
//!     solver's time is compared against.
//!
//! Members per hour of the real avaKot ensemble are measured with the command itself
//! (`granava --quiet hazard configs/hazard-avakot.toml --members 1000 --out DIR`; its report
//! prints them): a criterion sample of it would take an hour.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use granava::config::SceneBase;
use granava::hazard::{Ensemble, accum::Accum, run};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn accumulate(c: &mut Criterion) {
    // The avaKot ensemble without its posterior (the bench must not need a calibration).
    let dir = tempfile::tempdir().expect("temp dir");
    let text = std::fs::read_to_string(root().join("configs/hazard-avakot.toml"))
        .expect("configs/hazard-avakot.toml");
    let mut t: toml::Table = toml::from_str(&text).expect("ensemble TOML");
    t.remove("posterior");
    t.remove("site");
    t.insert(
        "scene".into(),
        toml::Value::String(root().join("configs/avakot.toml").display().to_string()),
    );
    let ens_path = dir.path().join("ens.toml");
    std::fs::write(&ens_path, toml::to_string(&t).expect("TOML")).expect("write");
    let ens = Ensemble::load(&ens_path, Some(4)).expect("ensemble");
    let (row, outcome) = run::run_member(&ens, 0);
    let outcome = outcome.expect("member 0 runs");
    let mut g = c.benchmark_group("hazard_accumulate");
    g.throughput(Throughput::Elements(ens.base.scene.dem.geom.len() as u64));
    g.bench_function("avakot_member", |b| {
        b.iter_batched(
            || Accum::new(run::layout(&ens)),
            |mut acc| {
                acc.add(row.clone(), Some(&outcome));
                black_box(acc)
            },
            criterion::BatchSize::LargeInput,
        )
    });
    g.finish();
}

fn ensemble(c: &mut Criterion) {
    let ens = Ensemble::load(&root().join("configs/hazard-test.toml"), None).expect("ensemble");
    let mut g = c.benchmark_group("hazard_ensemble");
    g.sample_size(10);
    g.throughput(Throughput::Elements(ens.members() as u64));
    g.bench_function("inclined_plane_12_members", |b| {
        b.iter(|| {
            let out = tempfile::tempdir().expect("temp dir");
            let req = run::Request {
                ens: &ens,
                out: out.path(),
                shard: None,
                resume: false,
                stop_after: None,
            };
            black_box(run::run(&req, &|_| {}, &|_| {}).expect("ensemble runs"))
        })
    });
    g.finish();
}

fn variant(c: &mut Criterion) {
    let base = SceneBase::load(&root().join("configs/avakot-granular.toml")).expect("scene");
    let mut g = c.benchmark_group("scene_variant");
    for (name, key, value) in [
        ("physics", "friction.phi_prime", 0.06),
        ("release", "release.thickness_m", 1.3),
    ] {
        let ov = [(key.to_string(), toml::Value::Float(value))];
        g.bench_function(name, |b| {
            b.iter(|| black_box(base.variant(&ov).expect("variant")))
        });
    }
    g.finish();
}

criterion_group!(benches, accumulate, ensemble, variant);
criterion_main!(benches);
