//! granava's solver against a plain reference kernel, in the same process, on the same wet grid.
//!
//! The reference is the textbook first-order scheme written for this bench only: structure of
//! arrays, every cell wet, HLL fluxes with the hydrostatic reconstruction of Audusse et al.
//! (2004) on x- and y-faces, the cell update and an implicit Coulomb friction step, all in
//! f64 on one thread, written so that the compiler vectorises it (branch-free faces over
//! contiguous rows, one sweep over the rows with the y-faces of a row computed once, while in
//! cache). It knows nothing of dry cells, boundaries, active regions, peaks, statistics or
//! checks, so it is an upper bound of what a first-order kernel can do per core on this
//! machine with the same compiler flags as granava. The same reference in f32 (twice the
//! lanes per vector, cheaper square roots and divisions) is what an f32 solver could gain at
//! most; `granava verify --f32-study` measures what an f32 state would cost in accuracy. Absolute times drift between machines by
//! 2–3×, and a shared host's within minutes; the figure to quote is the fraction granava
//! reaches of the reference, printed first (the median over rounds that time every case once,
//! each ratio within its round), then the criterion groups run as usual.
//!
//! Cases: a 2 m layer over a whole 30° plane (descending with x), 256² cells of 5 m, first
//! order, 200 steps of the reference against a 10 s granava run (cell updates counted by the
//! solver); granava with Coulomb (μ 0.3), Voellmy (μ 0.155, ξ 1000) and the granular law
//! (the paper's dry constants) in its regularised form and in the paper's form as printed, on
//! 1 thread; and 2 threads on a 320² grid (102,400 active cells) for the thread scaling.

use std::hint::black_box;
use std::ops::{Add, Div, Mul, Neg, Sub};
use std::time::Instant;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use granava::physics::Friction;
use granava::physics::granular::{GranularParams, ResistanceForm};
use granava::scene::{Order, Scene};
use granava::solver::{RunOptions, run};
use granava::terrain::{GridGeom, Raster};
use granava::verify::scene_on;

const CELL_M: f64 = 5.0;
const G: f64 = 9.81;
const SLOPE_DEG: f64 = 30.0;

/// The reference's number type: f64, or f32 for what an f32 kernel gains.
trait Real:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// The bits of a non-negative value, ordered as the values are.
    type Bits: Copy + Ord;
    const NAME: &'static str;
    fn of(x: f64) -> Self;
    fn sqrt(self) -> Self;
    fn max(self, o: Self) -> Self;
    fn min(self, o: Self) -> Self;
    fn bits(self) -> Self::Bits;
    fn from_bits(b: Self::Bits) -> Self;
    fn to_f64(self) -> f64;
}

macro_rules! real {
    ($t:ty, $b:ty, $name:literal) => {
        impl Real for $t {
            type Bits = $b;
            const NAME: &'static str = $name;
            fn of(x: f64) -> Self {
                x as $t
            }
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            fn max(self, o: Self) -> Self {
                <$t>::max(self, o)
            }
            fn min(self, o: Self) -> Self {
                <$t>::min(self, o)
            }
            fn bits(self) -> $b {
                self.to_bits()
            }
            fn from_bits(b: $b) -> Self {
                <$t>::from_bits(b)
            }
            fn to_f64(self) -> f64 {
                self as f64
            }
        }
    };
}
real!(f64, u64, "f64");
real!(f32, u32, "f32");

/// The reference scheme's state: conserved variables and the bed, row-major, all wet.
/// Velocities are computed once per cell and step; per face, two square roots and one
/// division (HLL); per cell, the update, one square root and one division (friction).
struct Reference<R> {
    nx: usize,
    ny: usize,
    dx: R,
    /// Pressure coefficient g cos²θ (horizontal-grid form, as granava).
    k: R,
    /// g cosθ μ: the Coulomb friction per unit depth.
    fric: R,
    z: Vec<R>,
    h: Vec<R>,
    hu: Vec<R>,
    hv: Vec<R>,
    /// Velocities, once per cell and step.
    u: Vec<R>,
    v: Vec<R>,
    /// Fluxes of one row of x-faces, and of the y-faces behind and ahead of the row being
    /// updated (a rolling pair: each row of y-faces is computed once, while it is in cache).
    fx: FaceRow<R>,
    fy_behind: FaceRow<R>,
    fy_ahead: FaceRow<R>,
    dt: R,
}

/// Fluxes of a row of faces: mass, momentum seen from the left and from the right cell
/// (they differ by the well-balancing correction), tangential momentum.
struct FaceRow<R> {
    m: Vec<R>,
    ml: Vec<R>,
    mr: Vec<R>,
    t: Vec<R>,
}

impl<R: Real> FaceRow<R> {
    fn new(n: usize) -> Self {
        let zero = vec![R::of(0.0); n];
        Self {
            m: zero.clone(),
            ml: zero.clone(),
            mr: zero.clone(),
            t: zero,
        }
    }
}

/// One face between cells l and r with normal velocity components (ul, ur) and tangential
/// (tl, tr): the hydrostatic reconstruction, HLL, and the well-balancing corrections.
/// Written without branches (HLL's three cases as the one formula with the wave speeds
/// clamped at 0, which gives the upwind flux where both waves go one way) so that the
/// compiler vectorises the face loops; returns the fluxes and the largest wave speed.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn face<R: Real>(k: R, hl: R, zl: R, ul: R, tl: R, hr: R, zr: R, ur: R, tr: R) -> (R, R, R, R, R) {
    let (zero, half, one) = (R::of(0.0), R::of(0.5), R::of(1.0));
    let zf = zl.max(zr);
    let hls = (hl + zl - zf).max(zero);
    let hrs = (hr + zr - zf).max(zero);
    let (cl, cr) = ((k * hls).sqrt(), (k * hrs).sqrt());
    let sl = (ul - cl).min(ur - cr).min(zero);
    let sr = (ul + cl).max(ur + cr).max(zero);
    let (fl0, fl1) = (hls * ul, hls * ul * ul + half * k * hls * hls);
    let (fr0, fr1) = (hrs * ur, hrs * ur * ur + half * k * hrs * hrs);
    let d = sr - sl;
    let inv = one / if d > zero { d } else { one };
    let m = (sr * fl0 - sl * fr0 + sl * sr * (hrs - hls)) * inv;
    let q = (sr * fl1 - sl * fr1 + sl * sr * (hrs * ur - hls * ul)) * inv;
    let ml = q + half * k * (hl * hl - hls * hls);
    let mr = q + half * k * (hr * hr - hrs * hrs);
    let t = m * if m > zero { tl } else { tr };
    (m, ml, mr, t, (-sl).max(sr))
}

/// Cells of one side of a run of faces: depth, bed, normal and tangential velocity.
#[derive(Clone, Copy)]
struct Side<'a, R> {
    h: &'a [R],
    z: &'a [R],
    un: &'a [R],
    ut: &'a [R],
}

impl<'a, R> Side<'a, R> {
    fn sub(self, r: std::ops::Range<usize>) -> Side<'a, R> {
        Side {
            h: &self.h[r.clone()],
            z: &self.z[r.clone()],
            un: &self.un[r.clone()],
            ut: &self.ut[r],
        }
    }
}

/// The faces between `l` and `r` cell by cell, into `o` from index `at`; returns the largest
/// wave speed. The speeds are not negative, so their maximum is taken over their bits: LLVM
/// vectorises an integer maximum, not a floating-point one.
#[inline(always)]
fn faces<R: Real>(k: R, l: Side<R>, r: Side<R>, o: &mut FaceRow<R>, at: usize) -> R {
    let n = l.h.len();
    let r = r.sub(0..n);
    let (lz, lu, lt) = (&l.z[..n], &l.un[..n], &l.ut[..n]);
    let (om, oml) = (&mut o.m[at..at + n], &mut o.ml[at..at + n]);
    let (omr, ot) = (&mut o.mr[at..at + n], &mut o.t[at..at + n]);
    let mut smax = R::of(0.0).bits();
    for i in 0..n {
        let (m, ml, mr, t, s) = face(
            k, l.h[i], lz[i], lu[i], lt[i], r.h[i], r.z[i], r.un[i], r.ut[i],
        );
        om[i] = m;
        oml[i] = ml;
        omr[i] = mr;
        ot[i] = t;
        smax = smax.max(s.bits());
    }
    R::from_bits(smax)
}

impl<R: Real> Reference<R> {
    fn new(nx: usize, ny: usize) -> Self {
        let th = SLOPE_DEG.to_radians();
        let n = nx * ny;
        let mut z = vec![R::of(0.0); n];
        for j in 0..ny {
            for i in 0..nx {
                z[j * nx + i] = R::of(2000.0 - th.tan() * (i as f64 + 0.5) * CELL_M);
            }
        }
        let k = G * th.cos().powi(2);
        Self {
            nx,
            ny,
            dx: R::of(CELL_M),
            k: R::of(k),
            fric: R::of(G * th.cos() * 0.3),
            z,
            h: vec![R::of(2.0); n],
            hu: vec![R::of(0.0); n],
            hv: vec![R::of(0.0); n],
            u: vec![R::of(0.0); n],
            v: vec![R::of(0.0); n],
            fx: FaceRow::new(nx + 1),
            fy_behind: FaceRow::new(nx),
            fy_ahead: FaceRow::new(nx),
            dt: R::of(0.45 * CELL_M / (2.0 * (k * 2.0).sqrt())),
        }
    }

    /// One first-order step; returns the cells updated. Boundaries are transmissive (the
    /// ghost repeats the edge cell). One sweep over the rows: the y-faces ahead of a row, its
    /// x-faces, then its update and the implicit Coulomb step.
    fn step(&mut self) -> usize {
        let (nx, ny, k) = (self.nx, self.ny, self.k);
        let r = self.dt / self.dx;
        let (zero, one) = (R::of(0.0), R::of(1.0));
        for c in 0..nx * ny {
            let inv = one / self.h[c];
            self.u[c] = self.hu[c] * inv;
            self.v[c] = self.hv[c] * inv;
        }
        let fric_dt = self.fric * self.dt;
        let mut smax = zero;
        for j in 0..ny {
            let (h, z, u, v) = (&self.h, &self.z, &self.u, &self.v);
            let row = |j: usize| j * nx..(j + 1) * nx;
            // y-faces: normal velocity v, tangential u.
            let ys = |j: usize| Side {
                h: &h[row(j)],
                z: &z[row(j)],
                un: &v[row(j)],
                ut: &u[row(j)],
            };
            if j == 0 {
                smax = smax.max(faces(k, ys(0), ys(0), &mut self.fy_behind, 0));
            }
            let ahead = ys((j + 1).min(ny - 1));
            smax = smax.max(faces(k, ys(j), ahead, &mut self.fy_ahead, 0));
            // x-faces of the row: the interior ones, then the two edges.
            let xs = Side {
                h: &h[row(j)],
                z: &z[row(j)],
                un: &u[row(j)],
                ut: &v[row(j)],
            };
            let fx = &mut self.fx;
            smax = smax.max(faces(k, xs.sub(0..nx - 1), xs.sub(1..nx), fx, 1));
            smax = smax.max(faces(k, xs.sub(0..1), xs.sub(0..1), fx, 0));
            let last = xs.sub(nx - 1..nx);
            smax = smax.max(faces(k, last, last, fx, nx));
            let (fyl, fyr) = (&self.fy_behind, &self.fy_ahead);
            let (hc, qxc, qyc) = (
                &mut self.h[row(j)],
                &mut self.hu[row(j)],
                &mut self.hv[row(j)],
            );
            for i in 0..nx {
                let h = hc[i] - r * (fx.m[i + 1] - fx.m[i] + fyr.m[i] - fyl.m[i]);
                let qx = qxc[i] - r * (fx.ml[i + 1] - fx.mr[i] + fyr.t[i] - fyl.t[i]);
                let qy = qyc[i] - r * (fx.t[i + 1] - fx.t[i] + fyr.ml[i] - fyl.mr[i]);
                // Backward Euler on |q|: friction stops, never reverses.
                let ms = (qx * qx + qy * qy).sqrt();
                let f = if ms > zero {
                    (ms - fric_dt * h).max(zero) / ms
                } else {
                    zero
                };
                hc[i] = h;
                qxc[i] = qx * f;
                qyc[i] = qy * f;
            }
            std::mem::swap(&mut self.fy_behind, &mut self.fy_ahead);
        }
        self.dt = R::of(0.45) * self.dx / smax.max(R::of(1e-12));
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

/// The granular law with the paper's dry constants, in resistance form `form`.
fn granular(form: ResistanceForm) -> Friction {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/gongen-dry.toml");
    let (_, sc) = granava::config::load_scene(&path, &[]).expect("configs/gongen-dry.toml");
    let Friction::Granular(g) = sc.friction else {
        panic!("configs/gongen-dry.toml: the granular law");
    };
    let params = GranularParams { form, ..g.params };
    Friction::Granular(Box::new(params.into()))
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
    // Flocculation and deposition off (erosion is off in `scene_on`; deposition is on by
    // default with the granular law, a serial pass over every cell): this measures the kernel
    // and the friction law, as the reference does.
    sc.snow.flocculation = false;
    sc.deposition.enabled = Some(false);
    sc
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("rayon pool")
}

/// Cell updates per second of one run of the reference in `R` over `steps` steps.
fn reference_rate<R: Real>(n: usize, steps: usize) -> f64 {
    let mut r = Reference::<R>::new(n, n);
    let t0 = Instant::now();
    let mut cells = 0;
    for _ in 0..steps {
        cells += r.step();
    }
    assert!(
        r.h.iter().all(|h| h.to_f64().is_finite()),
        "{} reference",
        R::NAME
    );
    black_box(&r.h);
    cells as f64 / t0.elapsed().as_secs_f64()
}

/// Cell updates per second of one run of granava's solver in the pool `p`.
fn granava_rate(sc: &Scene, p: &rayon::ThreadPool) -> f64 {
    let t0 = Instant::now();
    let o = p.install(|| run(sc, &RunOptions::default(), &mut ()).expect("run"));
    o.cell_updates as f64 / t0.elapsed().as_secs_f64()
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
        ("granular", granular(ResistanceForm::Regularised)),
        ("paper", granular(ResistanceForm::Paper)),
    ]
}

/// Rounds of the summary: each times every case once, one after the other.
const ROUNDS: usize = 7;

/// Median and range of per-round values.
fn spread(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[0], v[v.len() - 1])
}

/// The fractions, printed before criterion's own groups. A shared host's speed drifts by 2× within
/// minutes, so each ratio is taken between neighbouring runs of one round and the median over
/// the rounds is the figure; timing each case in a block of its own would set one spell of
/// the host against another.
fn summary() {
    let n = 256;
    let big = 320;
    let laws = laws();
    let scenes: Vec<Scene> = laws
        .iter()
        .map(|(_, law)| wet_scene(n, law.clone(), 10.0))
        .collect();
    let big_scene = wet_scene(
        big,
        Friction::Voellmy {
            mu: 0.155,
            xi: 1000.0,
        },
        5.0,
    );
    let (p1, p2) = (pool(1), pool(2));
    let mut reference = Vec::new();
    let mut f32_ratio = Vec::new();
    let mut fractions = vec![Vec::new(); laws.len()];
    let mut scaling = Vec::new();
    // Every granava run sits between two reference runs (and the 2-thread run between two
    // 1-thread runs); its ratio is against their mean, so a drift of the host's speed within
    // the round cancels to first order.
    for _ in 0..ROUNDS {
        let mut before = reference_rate::<f64>(n, 200);
        f32_ratio.push(reference_rate::<f32>(n, 200) / before);
        reference.push(before);
        for (f, sc) in fractions.iter_mut().zip(&scenes) {
            let g = granava_rate(sc, &p1);
            let after = reference_rate::<f64>(n, 200);
            f.push(g / (0.5 * (before + after)));
            before = after;
        }
        let one = granava_rate(&big_scene, &p1);
        let two = granava_rate(&big_scene, &p2);
        scaling.push(two / (0.5 * (one + granava_rate(&big_scene, &p1))));
    }
    println!(
        "kernel summary (f64, first order; {ROUNDS} rounds, each granava run against the reference runs on either side of it; median [range] of the rounds):"
    );
    let (m, lo, hi) = spread(reference);
    println!(
        "  reference kernel, 1 thread, {n}²: {:.1} M cell updates/s [{:.1}–{:.1}]",
        m / 1e6,
        lo / 1e6,
        hi / 1e6
    );
    let (m, lo, hi) = spread(f32_ratio);
    println!(
        "  reference kernel in f32, 1 thread, {n}²: {m:.2}× the f64 reference [{lo:.2}–{hi:.2}]"
    );
    for ((name, _), f) in laws.iter().zip(fractions) {
        let (m, lo, hi) = spread(f);
        println!(
            "  granava {name:<9} 1 thread, {n}²: {:.0} % of the reference [{:.0}–{:.0} %]",
            100.0 * m,
            100.0 * lo,
            100.0 * hi
        );
    }
    let (m, lo, hi) = spread(scaling);
    println!(
        "  granava voellmy, {big}² ({} cells), 2 threads against 1: scaling {m:.2}× [{lo:.2}–{hi:.2}]",
        big * big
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
            let mut r = Reference::<f64>::new(n, n);
            for _ in 0..steps {
                r.step();
            }
            black_box(r.h[0])
        })
    });
    g.bench_function("reference_f32", |b| {
        b.iter(|| {
            let mut r = Reference::<f32>::new(n, n);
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
