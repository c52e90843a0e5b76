//! The implicit friction at the end of each step and the explicit friction of the first
//! stage (SSP-RK2), per row: the law chosen once per row, four cells at a time where the
//! cells allow it (the same bits as one at a time), then the forest's drag.

use super::context::{ResCtx, RowCtx, RowMomentum, RowSpan};
use super::kernel::Fields;
use super::lanes::{f64x4, four, put};
use crate::physics::coulomb::Coulomb;
use crate::physics::granular::{GranularLaw, c1_of_nu};
use crate::physics::resistance::drag_momentum;
use crate::physics::select::{max, max4};
use crate::physics::voellmy::Voellmy;
use crate::physics::{BasalLanes, BasalState, Friction, FrictionLaw, G};

/// Backward-Euler friction on the momentum magnitude of cells `lo..hi` of a row, direction
/// kept. Friction per unit horizontal area on the horizontal momentum is g H cosθ μ_b · v/|u_s|;
/// with `numerics.curvature`, g cosθ is the normal acceleration g_n of `curvature.rs` (chosen
/// once per row, so that a scene without it runs the loop it always ran).
#[inline]
pub(super) fn friction_row(cx: &RowCtx, dt: f64, span: RowSpan, q: &mut RowMomentum) {
    // The law chosen once per row, not per cell: each law's loop then computes only what that
    // law reads of the basal state (Voellmy and Coulomb read no speed, no c1).
    match cx.law {
        Friction::Coulomb { mu } => {
            let law = Coulomb { mu: *mu };
            friction_law_row(cx, &law, dt, span, q)
        }
        Friction::Voellmy { mu, xi } => {
            let law = Voellmy { mu: *mu, xi: *xi };
            friction_law_row(cx, &law, dt, span, q)
        }
        Friction::Granular(g) => friction_law_row(cx, &g.law, dt, span, q),
        Friction::Samosat(s) => {
            let law = s.law();
            friction_law_row(cx, &law, dt, span, q)
        }
    }
    if let Some(r) = cx.res {
        drag_cells(cx, r, dt, span, q);
    }
}

/// The first stage's friction (SSP-RK2): forward Euler over `dt` at the stage's source `a` on
/// the stage's result b* (cells `lo..hi` of a row): |b| = max(|b*| − dt r(a), 0) in the
/// direction of b*, r(a) the rate at which friction (and the forest's drag) takes horizontal
/// momentum from a, g H cos_n μ_b(a)/rr + c_res rr |q|²/(cosθ H²). With the last update's
/// backward-Euler friction over dt/2 (`Sim::friction_dt`) the step treats friction by the
/// trapezoidal rule and driving by Heun's: second order for any law, and exact for a block at
/// constant deceleration. The clamp keeps what the implicit step keeps: friction stops a flow
/// (a cell at rest under its yield stays at rest) and never reverses it. At a cell dry in `a`
/// the rate is b*'s own.
pub(super) fn explicit_friction_row(
    cx: &RowCtx,
    dt: f64,
    span: RowSpan,
    a: &Fields,
    q: &mut RowMomentum,
) {
    match cx.law {
        Friction::Coulomb { mu } => {
            let law = Coulomb { mu: *mu };
            explicit_cells(cx, &law, dt, span, a, q)
        }
        Friction::Voellmy { mu, xi } => {
            let law = Voellmy { mu: *mu, xi: *xi };
            explicit_cells(cx, &law, dt, span, a, q)
        }
        Friction::Granular(g) => explicit_cells(cx, &g.law, dt, span, a, q),
        Friction::Samosat(s) => {
            let law = s.law();
            explicit_cells(cx, &law, dt, span, a, q)
        }
    }
}

#[inline(always)]
fn explicit_cells<L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    dt: f64,
    span: RowSpan,
    a: &Fields,
    q: &mut RowMomentum,
) {
    let RowSpan { row0, lo, hi } = span;
    let (hr, qxr, qyr) = (q.h, &mut *q.qx, &mut *q.qy);
    let m = cx.m;
    // SAFETY: only the task of this row calls this for the row (rows.rs contract).
    let mut memo = cx
        .memo
        .as_ref()
        .map(|mc| unsafe { (mc.c1.slice(row0, m.nx), mc.ks.slice(row0, m.nx), mc.law) });
    let forest = cx.res.as_ref().map(|r| unsafe { r.c.slice(row0, m.nx) });
    let mut i = lo;
    if cx.curv.is_none() {
        while i + 4 <= hi {
            explicit_four(
                cx,
                law,
                memo.as_mut(),
                forest.as_deref(),
                dt,
                row0,
                i,
                a,
                hr,
                qxr,
                qyr,
            );
            i += 4;
        }
    }
    for i in i..hi {
        let c = row0 + i;
        if hr[i] <= 0.0 {
            qxr[i] = 0.0;
            qyr[i] = 0.0;
            continue;
        }
        let (qx, qy) = (qxr[i], qyr[i]);
        let ms = (qx * qx + qy * qy).sqrt();
        if ms == 0.0 {
            continue;
        }
        // The state the rate is taken at: a, or b* where a is dry.
        let (h, sx, sy) = if a.h[c] > 0.0 {
            (a.h[c], a.qx[c], a.qy[c])
        } else {
            (hr[i], qx, qy)
        };
        let msa = (sx * sx + sy * sy).sqrt();
        // At rest in a the yield acts against b*'s direction.
        let rr = if msa > 0.0 {
            m.speed_ratio(c, sx, sy)
        } else {
            m.speed_ratio(c, qx, qy)
        };
        let cos = m.cos[c];
        let cos_n = match cx.curv {
            Some(k) => k.normal_cos(c, sx, sy, h, cos),
            None => cos,
        };
        let c1 = cx.n.map_or(0.0, |n| c1_of_nu(n[c] / h, cx.cs0, cx.d_ratio));
        let bare = BasalState {
            h: h * cos,
            speed: msa * rr / h,
            cos_theta: cos_n,
            tan_theta: m.tan[c],
            c1,
            k_sum: None,
        };
        let k_sum = memo
            .as_mut()
            .map(|(mc1, mks, g)| super::snow::k_sum_for(g, &bare, &mut mc1[i], &mut mks[i]));
        let state = BasalState { k_sum, ..bare };
        let mut rate = G * h * cos_n / rr * law.mu(&state);
        if let Some(cr) = &forest {
            rate += cr[i] * rr * msa * msa / (cos * h * h);
        }
        let f = max(ms - dt * rate, 0.0) / ms;
        qxr[i] = qx * f;
        qyr[i] = qy * f;
    }
}

/// `explicit_cells`' loop on cells `i..i + 4` of a row, without curvature: its operations in
/// its order in every lane, its branches as selects, the law's `mu4`, and the snowball fraction
/// and ΣK memo one lane at a time for the lanes that reach them in the one-cell loop, so that
/// every lane has the one-cell loop's bits (test
/// `four_lane_explicit_friction_is_the_one_cell_friction_bit_for_bit`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn explicit_four<L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    memo: Option<&mut (&mut [f64], &mut [f64], &GranularLaw)>,
    forest: Option<&[f64]>,
    dt: f64,
    row0: usize,
    i: usize,
    a: &Fields,
    hr: &[f64],
    qxr: &mut [f64],
    qyr: &mut [f64],
) {
    let m = cx.m;
    let c = row0 + i;
    let (zero, one) = (f64x4::splat(0.0), f64x4::splat(1.0));
    let (hb, qx, qy) = (four(hr, i), four(qxr, i), four(qyr, i));
    let ms = (qx * qx + qy * qy).sqrt();
    let (dry, rest) = (hb.simd_le(zero), ms.simd_eq(zero));
    if (dry | rest).all() {
        // No lane moves (a deposit, the region's dry margin): what the selects below give.
        put(qxr, i, dry.select(zero, qx));
        put(qyr, i, dry.select(zero, qy));
        return;
    }
    let ha = four(&a.h, c);
    let wet_a = ha.simd_gt(zero);
    let h = wet_a.select(ha, hb);
    let sx = wet_a.select(four(&a.qx, c), qx);
    let sy = wet_a.select(four(&a.qy, c), qy);
    let msa = (sx * sx + sy * sy).sqrt();
    let moving_a = msa.simd_gt(zero);
    let (dx, dy) = (moving_a.select(sx, qx), moving_a.select(sy, qy));
    let v2 = dx * dx + dy * dy;
    let vz = dx * four(&m.zx, c) + dy * four(&m.zy, c);
    let rr = v2.simd_eq(zero).select(one, (one + vz * vz / v2).sqrt());
    let cos = four(&m.cos, c);
    let (hn, speed, tan) = (h * cos, msa * rr / h, four(&m.tan, c));
    let (c1, k_sum) = match cx.n {
        Some(n) => {
            let lanes = (hn, speed, cos, tan);
            snow_lanes(cx, n, memo, c, i, (dry | rest).to_bitmask(), h, lanes)
        }
        None => (zero, None),
    };
    let state = BasalLanes {
        h: hn,
        speed,
        cos_theta: cos,
        tan_theta: tan,
        c1,
        k_sum,
    };
    let g = f64x4::splat(G);
    let mut rate = g * h * cos / rr * law.mu4(&state);
    if let Some(cr) = forest {
        rate += four(cr, i) * rr * msa * msa / (cos * h * h);
    }
    let f = max4(ms - f64x4::splat(dt) * rate, zero) / ms;
    put(qxr, i, dry.select(zero, rest.select(qx, qx * f)));
    put(qyr, i, dry.select(zero, rest.select(qy, qy * f)));
}

/// The forest's drag after the basal friction, backward Euler like it (operator splitting
/// within the one implicit step): τ_res = ρ c_res |u|² per unit bed area becomes, on the
/// horizontal momentum m = |q|, dm/dt = −c_res rr m²/(cosθ H²) (rr = |u|/|v|, the same
/// projection as the friction's), solved by `physics::resistance::drag_momentum`: direction
/// kept, magnitude in [0, m*]. A cell whose depth or speed passes the destruction limits loses
/// its forest for good (its coefficient set to 0) and feels no drag from then on.
#[inline(never)]
fn drag_cells(cx: &RowCtx, r: ResCtx, dt: f64, span: RowSpan, q: &mut RowMomentum) {
    let RowSpan { row0, lo, hi } = span;
    let (hr, qxr, qyr) = (q.h, &mut *q.qx, &mut *q.qy);
    let m = cx.m;
    // SAFETY: only the task of this row calls this for the row (rows.rs contract).
    let cr = unsafe { r.c.slice(row0, m.nx) };
    for i in lo..hi {
        let cres = cr[i];
        let h = hr[i];
        if cres == 0.0 || h <= 0.0 {
            continue;
        }
        let c = row0 + i;
        let (qx, qy) = (qxr[i], qyr[i]);
        let ms = (qx * qx + qy * qy).sqrt();
        if ms == 0.0 {
            continue;
        }
        let rr = m.speed_ratio(c, qx, qy);
        let cos = m.cos[c];
        if h * cos > r.depth_m || ms * rr / h > r.speed_m_s {
            cr[i] = 0.0;
            continue;
        }
        let mm = drag_momentum(ms, dt * cres * rr / (cos * h * h));
        let f = mm / ms;
        qxr[i] = qx * f;
        qyr[i] = qy * f;
    }
}

/// `friction_row` with the law `law`, with or without the bed's curvature.
#[inline(always)]
fn friction_law_row<L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    dt: f64,
    span: RowSpan,
    q: &mut RowMomentum,
) {
    if cx.curv.is_some() {
        friction_cells::<true, L>(cx, law, dt, span, q)
    } else {
        friction_cells::<false, L>(cx, law, dt, span, q)
    }
}

/// `friction_row`'s loop; `CURV` (with `cx.curv` given) adds the centrifugal term. Without it
/// and without snowballs (the basal state then comes from the cell's own arrays alone), four
/// cells at a time (`friction_four`), the rest one by one (`friction_cell`): the same bits.
#[inline(always)]
fn friction_cells<const CURV: bool, L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    dt: f64,
    span: RowSpan,
    q: &mut RowMomentum,
) {
    let RowSpan { row0, lo, hi } = span;
    let (hr, qxr, qyr) = (q.h, &mut *q.qx, &mut *q.qy);
    let m = cx.m;
    // SAFETY: only the task of this row calls this for the row (rows.rs contract).
    let mut memo = cx
        .memo
        .as_ref()
        .map(|mc| unsafe { (mc.c1.slice(row0, m.nx), mc.ks.slice(row0, m.nx), mc.law) });
    let mut i = lo;
    if !CURV {
        // With snowballs or without, chosen once per row: without, the loop reads no ν.
        if cx.n.is_some() {
            while i + 4 <= hi {
                friction_four::<true, L>(cx, law, memo.as_mut(), dt, row0, i, hr, qxr, qyr);
                i += 4;
            }
        } else {
            while i + 4 <= hi {
                friction_four::<false, L>(cx, law, None, dt, row0, i, hr, qxr, qyr);
                i += 4;
            }
        }
    }
    for i in i..hi {
        let c = row0 + i;
        let h = hr[i];
        if h <= 0.0 {
            // Round-off negatives cannot occur under the CFL limit; a true zero has no momentum.
            qxr[i] = 0.0;
            qyr[i] = 0.0;
            continue;
        }
        let (qx, qy) = (qxr[i], qyr[i]);
        let ms = (qx * qx + qy * qy).sqrt();
        if ms == 0.0 {
            continue;
        }
        let rr = m.speed_ratio(c, qx, qy);
        let cos = m.cos[c];
        // g_n / g: the normal stress's cos θ, or with curvature cosθ (1 + vᵀ∇∇z v / g), floored.
        let cos_n = match cx.curv {
            Some(k) if CURV => k.normal_cos(c, qx, qy, h, cos),
            _ => cos,
        };
        let c1 = cx.n.map_or(0.0, |n| c1_of_nu(n[c] / h, cx.cs0, cx.d_ratio));
        let bare = BasalState {
            h: h * cos,
            speed: ms * rr / h,
            cos_theta: cos_n,
            tan_theta: m.tan[c],
            c1,
            k_sum: None,
        };
        let k_sum = memo
            .as_mut()
            .map(|(mc1, mks, g)| super::snow::k_sum_for(g, &bare, &mut mc1[i], &mut mks[i]));
        let state = BasalState { k_sum, ..bare };
        let mm = law.implicit_momentum(ms, dt * G * h * cos_n / rr, rr / h, &state);
        let f = mm / ms;
        qxr[i] = qx * f;
        qyr[i] = qy * f;
    }
}

/// The loop of `friction_cells` on cells `i..i + 4` of a row, without curvature: its
/// operations in its order in every lane (`Metric::speed_ratio` included), its two early exits
/// (a dry cell loses its momentum, a cell at rest keeps it) as selects, and the law's
/// `implicit_momentum4`; the snowball fraction and the ΣK memo, where the cells carry
/// snowballs, one lane at a time for the lanes that reach them in the one-cell loop. So every
/// lane has the bits of the one-cell loop (test
/// `four_lane_friction_is_the_one_cell_friction_bit_for_bit`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn friction_four<const SNOW: bool, L: FrictionLaw>(
    cx: &RowCtx,
    law: &L,
    memo: Option<&mut (&mut [f64], &mut [f64], &GranularLaw)>,
    dt: f64,
    row0: usize,
    i: usize,
    hr: &[f64],
    qxr: &mut [f64],
    qyr: &mut [f64],
) {
    let m = cx.m;
    let c = row0 + i;
    let (zero, one) = (f64x4::splat(0.0), f64x4::splat(1.0));
    let (h, qx, qy) = (four(hr, i), four(qxr, i), four(qyr, i));
    let (cos, tan) = (four(&m.cos, c), four(&m.tan, c));
    let (zx, zy) = (four(&m.zx, c), four(&m.zy, c));
    let v2 = qx * qx + qy * qy;
    let ms = v2.sqrt();
    let (dry, rest) = (h.simd_le(zero), ms.simd_eq(zero));
    if (dry | rest).all() {
        // No lane moves (a deposit, the region's dry margin): what the selects below give.
        put(qxr, i, dry.select(zero, qx));
        put(qyr, i, dry.select(zero, qy));
        return;
    }
    let vz = qx * zx + qy * zy;
    let rr = (one + vz * vz / v2).sqrt();
    let (hn, speed) = (h * cos, ms * rr / h);
    let (c1, k_sum) = match (SNOW, cx.n) {
        // The lanes the one-cell loop takes past its early exits (wet, moving).
        (true, Some(n)) => {
            let still = (dry | rest).to_bitmask();
            snow_lanes(cx, n, memo, c, i, still, h, (hn, speed, cos, tan))
        }
        _ => (zero, None),
    };
    let state = BasalLanes {
        h: hn,
        speed,
        cos_theta: cos,
        tan_theta: tan,
        c1,
        k_sum,
    };
    let a = f64x4::splat(dt) * f64x4::splat(G) * h * cos / rr;
    let mm = law.implicit_momentum4(ms, a, rr / h, &state);
    let f = mm / ms;
    put(qxr, i, dry.select(zero, rest.select(qx, qx * f)));
    put(qyr, i, dry.select(zero, rest.select(qy, qy * f)));
}

/// The snowball fraction c1 of four cells from H·ν (`n`) and depth `h`, and their ΣK from the
/// memo where there is one (`snow::k_sum_for` on each lane's basal state, from `lanes`: the
/// slope-normal depth, speed, cos θ and tan θ), one lane at a time for the lanes not in `skip`
/// (those the one-cell loops take past their early exits); 0 and ΣK 1 in the others, which
/// the caller selects away. Out of line: it runs only with snowballs, and inlined into the
/// cell update's loop (which inlines every law's friction) it slowed that loop for all laws.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn snow_lanes(
    cx: &RowCtx,
    n: &[f64],
    mut memo: Option<&mut (&mut [f64], &mut [f64], &GranularLaw)>,
    c: usize,
    i: usize,
    skip: u32,
    h: f64x4,
    lanes: (f64x4, f64x4, f64x4, f64x4),
) -> (f64x4, Option<f64x4>) {
    let hs = h.as_array();
    let mut c1s = [0.0; 4];
    let mut ks = [1.0; 4];
    for l in (0..4).filter(|l| skip & (1 << l) == 0) {
        c1s[l] = c1_of_nu(n[c + l] / hs[l], cx.cs0, cx.d_ratio);
        if let Some((mc1, mks, g)) = memo.as_deref_mut() {
            let lane = BasalState {
                h: lanes.0.as_array()[l],
                speed: lanes.1.as_array()[l],
                cos_theta: lanes.2.as_array()[l],
                tan_theta: lanes.3.as_array()[l],
                c1: c1s[l],
                k_sum: None,
            };
            ks[l] = super::snow::k_sum_for(g, &lane, &mut mc1[i + l], &mut mks[i + l]);
        }
    }
    let k_sum = memo.is_some().then(|| f64x4::from_array(ks));
    (f64x4::from_array(c1s), k_sum)
}

#[cfg(test)]
mod tests {
    use super::super::Sim;
    use super::super::context::{MemoCtx, row_ctx};
    use super::super::rows::Sp;
    use super::*;
    use crate::scene::Order;
    use crate::solver::RunOptions;
    use crate::terrain::{GridGeom, Raster};
    use crate::verify::scene_on;

    /// Rows of a rough bed (every cell its own slope and direction), each with dry cells, cells
    /// at rest, ones the friction stops, slow and fast ones, under each law (the granular law in
    /// both forms, its plug and shear regimes), without snowballs and with them (fresh snow and
    /// snowball fractions up to c̃_s0, the ΣK memo empty and then filled): the friction of whole
    /// rows, four cells at a time where four remain, gives each cell the bits of the same
    /// friction on that cell alone (the one-cell loop); so does the first stage's explicit
    /// friction (`explicit_friction_row`) from a source state with dry, resting and moving cells.
    #[test]
    fn four_lane_friction_is_the_one_cell_friction_bit_for_bit() {
        use crate::physics::granular::{GranularParams, ResistanceForm};
        use rand::rngs::StdRng;
        use rand::{Rng, SeedableRng};
        let mut rng = StdRng::seed_from_u64(0x9e37_79b9_7f4a_7c15);
        let (nx, ny) = (27, 6);
        let geom = GridGeom::new(nx, ny, 0.0, 0.0, 5.0);
        // The bed's slope changes from column to column, from flat through the granular paper
        // form's hand-over band (tanθ from a ≈ 0.029 to 0.037 with its default constants: both
        // of its terms weighted) to steep (Eq. 11's K > 0 from tanθ > α tanφ_s on), and 5 mm
        // of noise turns each cell its own way.
        let slopes = [0.0, 0.02, 0.03, 0.033, 0.036, 0.05, 0.3, 0.8, 1.5, 1.5];
        let mut z = 0.0;
        let profile: Vec<f64> = (0..nx)
            .map(|i| {
                z -= slopes[i % slopes.len()] * 5.0;
                z
            })
            .collect();
        let dem = Raster {
            geom,
            data: (0..nx * ny)
                .map(|c| profile[c % nx] + 0.005 * rng.random::<f64>())
                .collect(),
        };
        let granular = |form, paper_yield| {
            Friction::Granular(Box::new(
                GranularParams {
                    form,
                    paper_yield,
                    ..Default::default()
                }
                .into(),
            ))
        };
        let laws = [
            Friction::Coulomb { mu: 0.3 },
            Friction::Voellmy {
                mu: 0.155,
                xi: 1000.0,
            },
            granular(ResistanceForm::Regularised, false),
            granular(ResistanceForm::Paper, false),
            granular(ResistanceForm::Paper, true),
        ];
        // (law, with snowballs): without them every law; with them Voellmy (c1 read and
        // ignored, no memo) and both granular forms (with the memo).
        let cases = laws
            .iter()
            .map(|l| (l.clone(), false))
            .chain(laws.iter().skip(1).map(|l| (l.clone(), true)));
        for (law, snowballs) in cases {
            let sc = scene_on(dem.clone(), vec![0.0; nx * ny], law, Order::First, 1.0);
            let opts = RunOptions::default();
            let sim = Sim::new(&sc, &opts).unwrap();
            // H·ν per cell for the rows' depths below; the memo's slots start empty (c1 = 0).
            let mut n = vec![0.0; nx * ny];
            let (mut memo_c1, mut memo_ks) = (vec![0.0; nx * ny], vec![0.0; nx * ny]);
            let granular = match &sc.friction {
                Friction::Granular(g) => Some(&g.law),
                _ => None,
            };
            let mut rows = Vec::new();
            for j in 0..ny {
                let hr: Vec<f64> = (0..nx)
                    .map(|_| match rng.random_range(0..8) {
                        0 => 0.0,
                        1 => 1e-4 * rng.random::<f64>(),
                        _ => 3.0 * rng.random::<f64>(),
                    })
                    .collect();
                let mut q = || match rng.random_range(0..6) {
                    0 => 0.0,
                    1 => 0.01 * (rng.random::<f64>() - 0.5),
                    _ => 60.0 * (rng.random::<f64>() - 0.5),
                };
                let qx0: Vec<f64> = (0..nx).map(|_| q()).collect();
                let qy0: Vec<f64> = (0..nx).map(|_| q()).collect();
                for i in 0..nx {
                    let nu = match rng.random_range(0..4) {
                        0 => 1.0,
                        1 => 0.0,
                        _ => rng.random::<f64>(),
                    };
                    n[j * nx + i] = nu * hr[i];
                }
                rows.push((hr, qx0, qy0));
            }
            // The source state of the explicit friction: dry, resting and moving cells.
            let mut a = Fields::zeros(nx * ny);
            for c in 0..nx * ny {
                a.h[c] = match rng.random_range(0..5) {
                    0 => 0.0,
                    _ => 3.0 * rng.random::<f64>(),
                };
                if a.h[c] > 0.0 && rng.random_range(0..4) > 0 {
                    a.qx[c] = 60.0 * (rng.random::<f64>() - 0.5);
                    a.qy[c] = 60.0 * (rng.random::<f64>() - 0.5);
                }
            }
            // Twice: the memo's slots empty, then holding each cell's ΣK.
            for pass in 0..2 {
                let memo = granular.filter(|_| snowballs).map(|law| MemoCtx {
                    c1: Sp::new(&mut memo_c1),
                    ks: Sp::new(&mut memo_ks),
                    law,
                });
                let nu = snowballs.then_some(&n[..]);
                let ctx = row_ctx(&sim.m, &sc, &sim.thr, 0.0, 0, nu, None, None, memo);
                for (j, (hr, qx0, qy0)) in rows.iter().enumerate() {
                    let (lo, hi) = (j % 3, nx - j % 2);
                    let (mut qx, mut qy) = (qx0.clone(), qy0.clone());
                    friction_row(
                        &ctx,
                        0.05,
                        RowSpan::new(j * nx, lo, hi),
                        &mut RowMomentum::new(hr, &mut qx, &mut qy),
                    );
                    for i in 0..nx {
                        let (mut qxi, mut qyi) = (qx0.clone(), qy0.clone());
                        if (lo..hi).contains(&i) {
                            friction_row(
                                &ctx,
                                0.05,
                                RowSpan::new(j * nx, i, i + 1),
                                &mut RowMomentum::new(hr, &mut qxi, &mut qyi),
                            );
                        }
                        assert_eq!(
                            (qx[i].to_bits(), qy[i].to_bits()),
                            (qxi[i].to_bits(), qyi[i].to_bits()),
                            "{:?}, snowballs {snowballs}, pass {pass}, cell ({i}, {j}): h {}, \
                             H·ν {}, q ({}, {})",
                            sc.friction,
                            hr[i],
                            n[j * nx + i],
                            qx0[i],
                            qy0[i]
                        );
                    }
                    // The first stage's explicit friction, at a source state `a` of its own.
                    let (mut qx, mut qy) = (qx0.clone(), qy0.clone());
                    explicit_friction_row(
                        &ctx,
                        0.05,
                        RowSpan::new(j * nx, lo, hi),
                        &a,
                        &mut RowMomentum::new(hr, &mut qx, &mut qy),
                    );
                    for i in 0..nx {
                        let (mut qxi, mut qyi) = (qx0.clone(), qy0.clone());
                        if (lo..hi).contains(&i) {
                            explicit_friction_row(
                                &ctx,
                                0.05,
                                RowSpan::new(j * nx, i, i + 1),
                                &a,
                                &mut RowMomentum::new(hr, &mut qxi, &mut qyi),
                            );
                        }
                        assert_eq!(
                            (qx[i].to_bits(), qy[i].to_bits()),
                            (qxi[i].to_bits(), qyi[i].to_bits()),
                            "explicit {:?}, snowballs {snowballs}, pass {pass}, cell ({i}, {j})",
                            sc.friction,
                        );
                    }
                }
            }
            if snowballs && granular.is_some() {
                assert!(
                    memo_c1.iter().any(|&c1| c1 > 0.0),
                    "{:?}: some cells carried snowballs",
                    sc.friction
                );
            }
        }
    }

    /// One Coulomb friction step (μ = 0.3, dt = 0.01 s) of H = 2 m moving at 20 m/s along x at
    /// the apex of a parabolic bed z = ±(x − x₀)²/(2R): the momentum loses dt μ H g_n with
    /// g_n = g + κu² (κ = ±1/R, θ = 0 at the apex; exact on a quadratic), g without
    /// `numerics.curvature`, and (almost) nothing where u²/R > g would lift the flow off the
    /// crest (g_n at its floor).
    #[test]
    fn friction_feels_the_bed_curvature() {
        let (h, u, dt, mu) = (2.0, 20.0, 0.01, 0.3);
        for (sign, r, curvature) in [
            (1.0, 50.0, true),
            (-1.0, 50.0, true),
            (-1.0, 50.0, false),
            (-1.0, 10.0, true),
        ] {
            let geom = GridGeom::new(21, 5, 0.0, 0.0, 5.0);
            let mut dem = Raster {
                geom: geom.clone(),
                data: vec![0.0; 105],
            };
            for j in 0..5 {
                for i in 0..21 {
                    let x = geom.center(i, j).0 - 52.5;
                    dem.data[j * 21 + i] = sign * x * x / (2.0 * r);
                }
            }
            let mut sc = scene_on(
                dem,
                vec![0.0; 105],
                Friction::Coulomb { mu },
                Order::Second,
                1.0,
            );
            sc.numerics.curvature = curvature;
            let opts = RunOptions::default();
            let sim = Sim::new(&sc, &opts).unwrap();
            let ctx = row_ctx(
                &sim.m,
                &sc,
                &sim.thr,
                0.0,
                0,
                None,
                sim.curv.as_ref(),
                None,
                None,
            );
            let (row0, i) = (2 * 21, 10);
            assert_eq!(sim.m.tan[row0 + i], 0.0, "the apex is flat");
            let hr = vec![h; 21];
            let (mut qx, mut qy) = (vec![h * u; 21], vec![0.0; 21]);
            friction_row(
                &ctx,
                dt,
                RowSpan::new(row0, i, i + 1),
                &mut RowMomentum::new(&hr, &mut qx, &mut qy),
            );
            let gn = if curvature {
                (G + sign * u * u / r).max(crate::solver::curvature::LIFT_OFF * G)
            } else {
                G
            };
            let want = h * u - dt * mu * h * gn;
            assert!(
                (qx[i] - want).abs() <= 1e-12 * h * u,
                "sign {sign}, R {r}, curvature {curvature}: {} vs {want}",
                qx[i]
            );
            assert_eq!(qy[i], 0.0);
        }
    }
}
