//! granava's solver against a plain reference kernel, in the same process, on the same wet grid.
//!
//! The reference is the textbook first-order scheme written for this bench only: structure of
//! arrays, every cell wet, HLL fluxes with the hydrostatic reconstruction of Audusse et al.
//! (2004) on x- and y-faces, the cell update and an implicit Coulomb friction step, all in
//! f64 on one thread. It knows nothing of dry cells, boundaries, active regions, peaks,
//! statistics or checks, so it is an upper bound of what a first-order kernel can do per core on
//! this machine. Absolute times drift between machines by 2–3×; the figure to quote is the
//! fraction granava reaches of the reference, printed first (best of 3 timed runs each), then
//! the criterion groups run as usual.
//!
//! Cases: a 2 m layer over a whole 30° plane (descending with x), 256² cells of 5 m, first
//! order, 200 steps of the reference against a 10 s granava run (cell updates counted by the
//! solver); granava with Coulomb (μ 0.3), Voellmy (μ 0.155, ξ 1000) and the granular law
//! (the paper's dry constants), on 1 thread; and 2 threads on a 320² grid (102,400 active
//! cells) for the thread scaling.

use std::hint::black_box;
use std::time::Instant;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use granava::physics::Friction;
use granava::scene::{Order, Scene};
use granava::solver::{RunOptions, run};
use granava::terrain::{GridGeom, Raster};
use granava::verify::scene_on;

const CELL_M: f64 = 5.0;
const G: f64 = 9.81;
const SLOPE_DEG: f64 = 30.0;

/// The reference scheme's state: conserved variables and the bed, row-major, all wet.
/// Velocities are computed once per cell and step; per face, two square roots and one
/// division (HLL); per cell, the update, one square root and one division (friction).
struct Reference {
    nx: usize,
    ny: usize,
    dx: f64,
    /// Pressure coefficient g cos²θ (horizontal-grid form, as granava).
    k: f64,
    /// g cosθ μ: the Coulomb friction per unit depth.
    fric: f64,
    z: Vec<f64>,
    h: Vec<f64>,
    hu: Vec<f64>,
    hv: Vec<f64>,
    /// Velocities, once per cell and step.
    u: Vec<f64>,
    v: Vec<f64>,
    /// Face fluxes of one row of x-faces and of all y-faces: mass, momentum seen from the left
    /// and right cell, tangential momentum.
    fx: [Vec<f64>; 4],
    fy: [Vec<f64>; 4],
    dt: f64,
}

#[inline(always)]
fn hll(hl: f64, ul: f64, hr: f64, ur: f64, k: f64) -> (f64, f64, f64) {
    let (cl, cr) = ((k * hl).sqrt(), (k * hr).sqrt());
    let sl = (ul - cl).min(ur - cr);
    let sr = (ul + cl).max(ur + cr);
    let (fl0, fl1) = (hl * ul, hl * ul * ul + 0.5 * k * hl * hl);
    let (fr0, fr1) = (hr * ur, hr * ur * ur + 0.5 * k * hr * hr);
    let inv = 1.0 / (sr - sl);
    let m0 = (sr * fl0 - sl * fr0 + sl * sr * (hr - hl)) * inv;
    let m1 = (sr * fl1 - sl * fr1 + sl * sr * (hr * ur - hl * ul)) * inv;
    let (f0, f1) = if sl >= 0.0 {
        (fl0, fl1)
    } else if sr <= 0.0 {
        (fr0, fr1)
    } else {
        (m0, m1)
    };
    (f0, f1, sl.abs().max(sr.abs()))
}

/// One face between cells l and r with normal velocity components (ul, ur) and tangential
/// (tl, tr): the hydrostatic reconstruction, HLL, and the well-balancing corrections.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn face(
    k: f64,
    hl: f64,
    zl: f64,
    ul: f64,
    tl: f64,
    hr: f64,
    zr: f64,
    ur: f64,
    tr: f64,
) -> (f64, f64, f64, f64, f64) {
    let zf = zl.max(zr);
    let hls = (hl + zl - zf).max(0.0);
    let hrs = (hr + zr - zf).max(0.0);
    let (m, q, s) = hll(hls, ul, hrs, ur, k);
    let ml = q + 0.5 * k * (hl * hl - hls * hls);
    let mr = q + 0.5 * k * (hr * hr - hrs * hrs);
    let t = m * if m > 0.0 { tl } else { tr };
    (m, ml, mr, t, s)
}

impl Reference {
    fn new(nx: usize, ny: usize) -> Self {
        let th = SLOPE_DEG.to_radians();
        let n = nx * ny;
        let mut z = vec![0.0; n];
        for j in 0..ny {
            for i in 0..nx {
                z[j * nx + i] = 2000.0 - th.tan() * (i as f64 + 0.5) * CELL_M;
            }
        }
        let k = G * th.cos().powi(2);
        Self {
            nx,
            ny,
            dx: CELL_M,
            k,
            fric: G * th.cos() * 0.3,
            z,
            h: vec![2.0; n],
            hu: vec![0.0; n],
            hv: vec![0.0; n],
            u: vec![0.0; n],
            v: vec![0.0; n],
            fx: std::array::from_fn(|_| vec![0.0; nx + 1]),
            fy: std::array::from_fn(|_| vec![0.0; nx * (ny + 1)]),
            dt: 0.45 * CELL_M / (2.0 * (k * 2.0).sqrt()),
        }
    }

    /// One first-order step; returns the cells updated. Boundaries are transmissive (the
    /// ghost repeats the edge cell).
    fn step(&mut self) -> usize {
        let (nx, ny, k) = (self.nx, self.ny, self.k);
        let r = self.dt / self.dx;
        let mut smax: f64 = 0.0;
        for c in 0..nx * ny {
            let inv = 1.0 / self.h[c];
            self.u[c] = self.hu[c] * inv;
            self.v[c] = self.hv[c] * inv;
        }
        // y-faces: face row fj between cell rows fj−1 and fj.
        for fj in 0..=ny {
            let (jl, jr) = (fj.saturating_sub(1), fj.min(ny - 1));
            for i in 0..nx {
                let (l, rr) = (jl * nx + i, jr * nx + i);
                let (hl, hr) = (self.h[l], self.h[rr]);
                let (vl, vr) = (self.v[l], self.v[rr]);
                let (ul, ur) = (self.u[l], self.u[rr]);
                let (m, ml, mr, t, s) = face(k, hl, self.z[l], vl, ul, hr, self.z[rr], vr, ur);
                let f = fj * nx + i;
                self.fy[0][f] = m;
                self.fy[1][f] = ml;
                self.fy[2][f] = mr;
                self.fy[3][f] = t;
                smax = smax.max(s);
            }
        }
        // Per row: x-faces, then the update and the implicit Coulomb step.
        let fric_dt = self.fric * self.dt;
        for j in 0..ny {
            let row = j * nx;
            for fi in 0..=nx {
                let (l, rr) = (row + fi.saturating_sub(1), row + fi.min(nx - 1));
                let (hl, hr) = (self.h[l], self.h[rr]);
                let (ul, ur) = (self.u[l], self.u[rr]);
                let (vl, vr) = (self.v[l], self.v[rr]);
                let (m, ml, mr, t, s) = face(k, hl, self.z[l], ul, vl, hr, self.z[rr], ur, vr);
                self.fx[0][fi] = m;
                self.fx[1][fi] = ml;
                self.fx[2][fi] = mr;
                self.fx[3][fi] = t;
                smax = smax.max(s);
            }
            for i in 0..nx {
                let c = row + i;
                let (yl, yr) = (j * nx + i, (j + 1) * nx + i);
                let h = self.h[c]
                    - r * (self.fx[0][i + 1] - self.fx[0][i] + self.fy[0][yr] - self.fy[0][yl]);
                let qx = self.hu[c]
                    - r * (self.fx[1][i + 1] - self.fx[2][i] + self.fy[3][yr] - self.fy[3][yl]);
                let qy = self.hv[c]
                    - r * (self.fx[3][i + 1] - self.fx[3][i] + self.fy[1][yr] - self.fy[2][yl]);
                // Backward Euler on |q|: friction stops, never reverses.
                let ms = (qx * qx + qy * qy).sqrt();
                let f = if ms > 0.0 {
                    (ms - fric_dt * h).max(0.0) / ms
                } else {
                    0.0
                };
                self.h[c] = h;
                self.hu[c] = qx * f;
                self.hv[c] = qy * f;
            }
        }
        self.dt = 0.45 * self.dx / smax.max(1e-12);
        nx * ny
    }
}

fn plane_dem(nx: usize, ny: usize) -> Raster<f64> {
    let geom = GridGeom::new(nx, ny, 0.0, 0.0, CELL_M);
    let slope = SLOPE_DEG.to_radians().tan();
    let mut dem = Raster::filled(geom, 0.0);
    for j in 0..ny {
        for i in 0..nx {
            dem.set(i, j, 2000.0 - slope * (i as f64 + 0.5) * CELL_M);
        }
    }
    dem
}

fn granular() -> Friction {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/gongen-dry.toml");
    let (_, sc) = granava::config::load_scene(&path, &[]).expect("configs/gongen-dry.toml");
    sc.friction
}

/// The wet plane with a friction law, first order, to t_end.
fn wet_scene(n: usize, friction: Friction, t_end_s: f64) -> Scene {
    let mut sc = scene_on(
        plane_dem(n, n),
        vec![2.0; n * n],
        friction,
        Order::First,
        t_end_s,
    );
    // Flocculation off (erosion and deposition are off in `scene_on`): this measures the
    // kernel and the friction law.
    sc.snow.flocculation = false;
    sc
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("rayon pool")
}

/// Best of three: cell updates per second of the reference over `steps` steps.
fn reference_rate(n: usize, steps: usize) -> f64 {
    (0..3)
        .map(|_| {
            let mut r = Reference::new(n, n);
            let t0 = Instant::now();
            let mut cells = 0;
            for _ in 0..steps {
                cells += r.step();
            }
            black_box(&r.h);
            cells as f64 / t0.elapsed().as_secs_f64()
        })
        .fold(0.0, f64::max)
}

/// Best of three: cell updates per second of granava's solver on `threads` threads.
fn granava_rate(sc: &Scene, threads: usize) -> f64 {
    let p = pool(threads);
    (0..3)
        .map(|_| {
            let t0 = Instant::now();
            let o = p.install(|| run(sc, &RunOptions::default(), &mut ()).expect("run"));
            o.cell_updates as f64 / t0.elapsed().as_secs_f64()
        })
        .fold(0.0, f64::max)
}

fn laws() -> Vec<(&'static str, Friction)> {
    vec![
        ("coulomb", Friction::Coulomb { mu: 0.3 }),
        (
            "voellmy",
            Friction::Voellmy {
                mu: 0.155,
                xi: 1000.0,
            },
        ),
        ("granular", granular()),
    ]
}

/// The fractions, printed before criterion's own groups.
fn summary() {
    let n = 256;
    let reference = reference_rate(n, 200);
    println!("kernel summary (cell updates per second, best of 3, f64, first order):");
    println!(
        "  reference kernel, 1 thread, {n}²: {:.1} M/s",
        reference / 1e6
    );
    for (name, law) in laws() {
        let sc = wet_scene(n, law, 10.0);
        let g = granava_rate(&sc, 1);
        println!(
            "  granava {name:<9} 1 thread, {n}²: {:.1} M/s = {:.0} % of the reference",
            g / 1e6,
            100.0 * g / reference
        );
    }
    let big = 320;
    let sc = wet_scene(
        big,
        Friction::Voellmy {
            mu: 0.155,
            xi: 1000.0,
        },
        5.0,
    );
    let (g1, g2) = (granava_rate(&sc, 1), granava_rate(&sc, 2));
    println!(
        "  granava voellmy, {big}² ({} cells): 1 thread {:.1} M/s, 2 threads {:.1} M/s: scaling {:.2}×",
        big * big,
        g1 / 1e6,
        g2 / 1e6,
        g2 / g1
    );
}

fn kernel(c: &mut Criterion) {
    summary();
    let n = 256;
    let mut g = c.benchmark_group("kernel_wet_256");
    g.sample_size(10);
    let steps = 100;
    g.throughput(Throughput::Elements((n * n * steps) as u64));
    g.bench_function("reference", |b| {
        b.iter(|| {
            let mut r = Reference::new(n, n);
            for _ in 0..steps {
                r.step();
            }
            black_box(r.h[0])
        })
    });
    for (name, law) in laws() {
        let sc = wet_scene(n, law, 10.0);
        let cells = run(&sc, &RunOptions::default(), &mut ())
            .expect("run")
            .cell_updates;
        g.throughput(Throughput::Elements(cells));
        let p = pool(1);
        g.bench_with_input(BenchmarkId::new("granava", name), &sc, |b, sc| {
            b.iter(|| {
                p.install(|| black_box(run(sc, &RunOptions::default(), &mut ()).expect("run")))
            })
        });
    }
    g.finish();
}

criterion_group!(benches, kernel);
criterion_main!(benches);
