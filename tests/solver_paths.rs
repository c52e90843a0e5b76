//! The solver's results do not depend on how it runs: the number of threads (passes split by
//! rows, or run on the calling thread below the parallel threshold) and `--profile` (friction
//! and statistics as passes of their own instead of fused into the last update) must give
//! the same bits. Checked on a Voellmy run with inflow-free release (the fused path) and a
//! granular run with inflow, erosion, deposition and snowballs (the unfused path).

use std::path::Path;

use granava::config::load_scene;
use granava::scene::Scene;
use granava::solver::{Outcome, RunOptions, run};

fn scene(name: &str, overrides: &[(&str, f64)]) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(name);
    let ov: Vec<(String, toml::Value)> = overrides
        .iter()
        .map(|(k, v)| (k.to_string(), toml::Value::Float(*v)))
        .collect();
    load_scene(&path, &ov).expect("shipped scene").1
}

fn run_on(sc: &Scene, threads: usize, profile: bool) -> Outcome {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    let opts = RunOptions {
        profile,
        ..RunOptions::default()
    };
    pool.install(|| run(sc, &opts, &mut ()).expect("run"))
}

/// Every field and figure of two outcomes, bit for bit (NaN equal to NaN).
fn assert_same(a: &Outcome, b: &Outcome, what: &str) {
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (name, x, y) in [
        ("peak_depth", &a.peak_depth, &b.peak_depth),
        ("peak_speed", &a.peak_speed, &b.peak_speed),
        ("peak_pressure", &a.peak_pressure_kpa, &b.peak_pressure_kpa),
        ("arrival", &a.arrival_s, &b.arrival_s),
        ("final_depth", &a.final_depth, &b.final_depth),
        ("final_speed", &a.final_speed, &b.final_speed),
        ("peak_c1", &a.peak_c1, &b.peak_c1),
        ("eroded_depth", &a.eroded_depth, &b.eroded_depth),
    ] {
        assert!(bits(x) == bits(y), "{what}: field {name} differs");
    }
    assert_eq!(a.steps, b.steps, "{what}: steps");
    assert_eq!(a.stop_reason, b.stop_reason, "{what}: stop reason");
    assert_eq!(
        a.simulated_time_s.to_bits(),
        b.simulated_time_s.to_bits(),
        "{what}: simulated time"
    );
    assert_eq!(
        a.budget.deposited_m3.to_bits(),
        b.budget.deposited_m3.to_bits(),
        "{what}: deposited volume"
    );
    assert_eq!(
        a.budget.outflow_m3.to_bits(),
        b.budget.outflow_m3.to_bits(),
        "{what}: outflow"
    );
    let series = |o: &Outcome| {
        o.series
            .iter()
            .map(|r| (r.flowing_volume_m3.to_bits(), r.max_speed_m_s.to_bits()))
            .collect::<Vec<_>>()
    };
    assert!(series(a) == series(b), "{what}: time series differ");
}

fn check(sc: &Scene, label: &str) -> (Outcome, granava::solver::Profile) {
    let plain = run_on(sc, 1, false);
    let profiled = run_on(sc, 1, true);
    let two = run_on(sc, 2, false);
    let two_profiled = run_on(sc, 2, true);
    assert_same(&plain, &profiled, &format!("{label}: 1 thread, profiled"));
    assert_same(&plain, &two, &format!("{label}: 2 threads"));
    assert_same(
        &plain,
        &two_profiled,
        &format!("{label}: 2 threads, profiled"),
    );
    assert!(plain.profile.is_none(), "no profile unless asked for");
    let p = profiled.profile.expect("profile asked for");
    let parts = [
        p.primitives_slopes_yfaces_s,
        p.xfaces_update_s,
        p.friction_s,
        p.statistics_s,
        p.processes_s,
        p.region_s,
        p.other_s,
    ];
    assert!(
        parts.iter().all(|s| s.is_finite() && *s >= 0.0),
        "{parts:?}"
    );
    assert!(p.xfaces_update_s > 0.0 && p.primitives_slopes_yfaces_s > 0.0);
    let stages = plain.steps
        * if sc.numerics.order == granava::scene::Order::Second {
            2
        } else {
            1
        };
    assert!(
        (p.mean_active_cells * stages as f64 - plain.cell_updates as f64).abs()
            <= 1e-6 * plain.cell_updates as f64,
        "mean active cells {} × {stages} stages ≠ {} cell updates",
        p.mean_active_cells,
        plain.cell_updates
    );
    (plain, p)
}

#[test]
fn voellmy_run_is_the_same_on_any_thread_count_and_when_profiled() {
    // 2.5 m cells: the flow covers more than the parallel threshold's cells, so the 2-thread
    // runs split passes by rows.
    let sc = scene("inclined-plane.toml", &[("terrain.synthetic.cell_m", 2.5)]);
    let (_, p) = check(&sc, "inclined plane");
    assert!(
        p.mean_active_cells > granava::solver::PAR_MIN_CELLS as f64,
        "{} active cells on average: the parallel passes were not exercised",
        p.mean_active_cells
    );
}

#[test]
fn granular_run_with_processes_is_the_same_on_any_thread_count_and_when_profiled() {
    let sc = scene(
        "gongen-dry.toml",
        &[
            ("terrain.synthetic.cell_m", 20.0),
            ("numerics.t_end_s", 120.0),
        ],
    );
    let (out, _) = check(&sc, "Gongen dry, 20 m");
    assert!(out.budget.eroded_m3 > 0.0, "the case must erode");
    assert!(out.max_c1 > 0.0, "the case must form snowballs");
}

/// Two avalanches far apart on a plane that varies only along x: the active region then has
/// empty rows between its two parts, its halo rows too. Each must run as it runs alone, bit
/// for bit (the terrain is the same along y, and neither reaches a side edge or the other, so
/// the pair is one avalanche and its translate), and the pair the same on any thread count.
#[test]
fn two_avalanches_far_apart_run_as_each_alone() {
    use granava::physics::Friction;
    use granava::scene::{Order, StopRule};
    use granava::terrain::{GridGeom, Raster};
    use granava::verify::scene_on;
    let (nx, ny, dx) = (80, 160, 5.0);
    let (rows, south, north) = (8, 40, 112);
    let build = |piles: &[usize]| {
        let geom = GridGeom::new(nx, ny, 0.0, 0.0, dx);
        let mut dem = Raster::filled(geom.clone(), 0.0);
        let mut release = vec![0.0; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                dem.set(i, j, 1000.0 - 0.6 * (i as f64 + 0.5) * dx);
                if (5..15).contains(&i) && piles.iter().any(|j0| (*j0..j0 + rows).contains(&j)) {
                    release[geom.idx(i, j)] = 2.0;
                }
            }
        }
        let mut sc = scene_on(
            dem,
            release,
            Friction::Coulomb { mu: 0.45 },
            Order::Second,
            40.0,
        );
        sc.numerics.stop = StopRule::TEnd;
        sc
    };
    let alone = run_on(&build(&[south]), 1, false);
    let reached = |j: usize| (0..nx).any(|i| alone.peak_depth[j * nx + i] > 0.0);
    assert!(
        !reached(0) && !reached(ny / 2),
        "the avalanche alone stays clear of the side edge and of the other's half"
    );
    let (pair, _) = check(&build(&[south, north]), "two avalanches");
    assert_eq!(alone.steps, pair.steps);
    let half = nx * (ny / 2);
    let bits = |v: &[f64]| v[..half].iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for (name, a, b) in [
        ("peak depth", &alone.peak_depth, &pair.peak_depth),
        ("final depth", &alone.final_depth, &pair.final_depth),
        ("arrival", &alone.arrival_s, &pair.arrival_s),
    ] {
        assert!(
            bits(a) == bits(b),
            "{name} of the southern avalanche differs"
        );
    }
    // The flow has left its rows' neighbourhood of the start: the run moved material.
    let moved = alone.final_depth[..half]
        .iter()
        .enumerate()
        .any(|(c, h)| *h > 0.0 && c % nx > 30);
    assert!(moved, "the avalanche ran down the plane");
}

/// A run given the DEM's metric computed once (`RunOptions::terrain`, as ensemble members and
/// calibration evaluations are) must give the bits of a run that computes its own; a run whose
/// bed moves (`numerics.live_metric` with erosion) changes its own copy and leaves the shared
/// one as computed; and a run on another DEM must not use it.
#[test]
fn a_shared_terrain_gives_the_same_bits_and_only_on_its_own_dem() {
    use granava::solver::Terrain;
    use std::sync::Arc;
    let with = |sc: &Scene, t: &Arc<Terrain>| {
        let opts = RunOptions {
            terrain: Some(t.clone()),
            ..RunOptions::default()
        };
        run(sc, &opts, &mut ()).expect("run")
    };
    let voellmy = scene("avakot.toml", &[("numerics.t_end_s", 20.0)]);
    let shared = Arc::new(Terrain::new(&voellmy.dem));
    assert_same(
        &run_on(&voellmy, 1, false),
        &with(&voellmy, &shared),
        "avaKot with the shared metric",
    );

    let mut live = scene(
        "gongen-dry.toml",
        &[
            ("terrain.synthetic.cell_m", 20.0),
            ("numerics.t_end_s", 60.0),
        ],
    );
    live.numerics.live_metric = true;
    let own = run_on(&live, 1, false);
    assert!(own.budget.eroded_m3 > 0.0, "the case must move its bed");
    let shared_live = Arc::new(Terrain::new(&live.dem));
    for k in 1..=2 {
        // The second run finds the shared metric as the first found it.
        assert_same(
            &own,
            &with(&live, &shared_live),
            &format!("Gongen with a live metric, run {k} on the shared metric"),
        );
    }

    // The release cell raised by 2 m: a different DEM, so the run computes its own metric.
    let mut moved = voellmy.clone();
    let c = (0..moved.release_depth.len())
        .max_by(|&a, &b| moved.release_depth[a].total_cmp(&moved.release_depth[b]))
        .expect("cells");
    moved.dem.data[c] += 2.0;
    let on_moved = with(&moved, &shared);
    assert_same(&run_on(&moved, 1, false), &on_moved, "a moved DEM");
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert!(
        bits(&on_moved.peak_depth) != bits(&with(&voellmy, &shared).peak_depth),
        "the moved cell must change the run, or the test shows nothing"
    );
}

#[test]
fn asking_for_snapshots_changes_no_bit_of_the_run() {
    // Granular with erosion and deposition: times between steps, on a sample time, past the end.
    let sc = scene(
        "gongen-dry.toml",
        &[
            ("terrain.synthetic.cell_m", 20.0),
            ("numerics.t_end_s", 120.0),
        ],
    );
    let plain = run(&sc, &RunOptions::default(), &mut ()).expect("run");
    let times = vec![0.25, 2.0, 7.77, 30.01, 30.04, 1e6];
    let opts = RunOptions {
        snapshot_times_s: times.clone(),
        ..RunOptions::default()
    };
    let snapped = run(&sc, &opts, &mut ()).expect("run");
    assert_same(&plain, &snapped, "with snapshots");
    let got: Vec<f64> = snapped.snapshots.iter().map(|s| s.t_s).collect();
    assert_eq!(got, times[..5], "every time before the end, none after");
    // Between two steps the fields lie between the steps' own: the peak depth bounds the
    // interpolated depth in every cell.
    for s in &snapped.snapshots {
        for (d, p) in s.depth.iter().zip(&plain.peak_depth) {
            assert!(
                *d >= 0.0 && *d <= p + 1e-12,
                "t = {}: depth {d} above peak {p}",
                s.t_s
            );
        }
    }
    assert!(snapped.snapshots[3].depth != snapped.snapshots[4].depth);
}

/// AvaFrame's samosAT (`law = "samosat"`, `variant = "auto"`) on the shipped inclined plane:
/// the 60 m × 60 m, 2 m release on 35° holds 3600 m² × 2 m / cos 35° ≈ 8790 m³ (< 25 000 m³),
/// so AvaFrame's rule takes the small calibration (μ = 0.22). With μ_b ≥ μ everywhere and
/// 2μ = 0.44 at rest the flow stops on the flat runout; volume is conserved to round-off; the
/// run has the same bits on any thread count and profiled (the law's loop in `finish`).
#[test]
fn samosat_run_on_the_inclined_plane_conserves_mass_stops_and_is_the_same_on_any_thread_count() {
    use granava::physics::{Friction, SamosatVariant};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("configs/inclined-plane.toml")).unwrap();
    let voellmy = "law = \"voellmy\"\nmu = 0.25\nxi = 1000.0\n";
    assert!(
        text.contains(voellmy),
        "the shipped plane's friction changed"
    );
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("plane-samosat.toml");
    std::fs::write(&p, text.replace(voellmy, "law = \"samosat\"\n")).unwrap();
    let (_, sc) = load_scene(&p, &[]).expect("samosat scene");
    let Friction::Samosat(s) = &sc.friction else {
        panic!("{:?}", sc.friction)
    };
    let c = s.choice.expect("chosen when the scene is resolved");
    assert!(c.auto && c.variant == SamosatVariant::Small, "{c:?}");
    let expected = 3600.0 * 2.0 / 35f64.to_radians().cos();
    assert!(
        (c.release_volume_m3 - expected).abs() < 0.02 * expected,
        "{} m³",
        c.release_volume_m3
    );
    assert_eq!(c.law.mu, 0.22);
    let (out, _) = check(&sc, "samosat inclined plane");
    assert!(
        out.budget.rel_error() < 1e-10,
        "mass balance {}",
        out.budget.rel_error()
    );
    assert!(
        (out.budget.released_m3 - c.release_volume_m3).abs() < 1e-6 * c.release_volume_m3,
        "the solver's released volume {} is the one the variant was chosen by {}",
        out.budget.released_m3,
        c.release_volume_m3
    );
    assert_eq!(out.budget.outflow_m3, 0.0, "it stays on the terrain");
    assert!(
        !matches!(
            out.stop_reason,
            granava::solver::StopReason::MaxSteps | granava::solver::StopReason::TEnd
        ),
        "it comes to rest: {:?}",
        out.stop_reason
    );
    let vmax = out.peak_speed.iter().copied().fold(0.0f64, f64::max);
    assert!(vmax > 5.0 && vmax < 60.0, "peak speed {vmax} m/s");
}
