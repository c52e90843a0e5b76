//! Tests of the calibration metrics (crates/granava-core/src/metrics.rs) on small hand-made grids, with the expected
//! values worked out by hand in the comments. Run with `cargo test --release --test integration metrics::`.

use approx::assert_relative_eq;
use granava::metrics::{
    Confusion, MetricError, MetricReport, Objective, SoftThreshold, VolumeRange, check_same_len,
    confusion, logistic, project_runout_point, runout_along_thalweg_m, runout_difference,
    soft_confusion, soft_csi, volume_log_distance, volume_log_ratio,
};
use granava::terrain::{GridGeom, Polyline};

// ------------------------------------------------------------------------------------------
// Helpers
// ------------------------------------------------------------------------------------------

/// A 4×4 mask drawn as text, the first line the NORTH row: `X` set, `.` clear. Stored row-major
/// with row 0 at the south, as every raster of the crate.
fn mask(rows: [&str; 4]) -> Vec<bool> {
    let g = GridGeom::new(4, 4, 0.0, 0.0, 1.0);
    let mut m = vec![false; g.len()];
    for (r, line) in rows.iter().enumerate() {
        let j = 3 - r; // first text line is the north row, j = 3
        for (i, ch) in line.split_whitespace().enumerate() {
            m[g.idx(i, j)] = ch == "X";
        }
    }
    m
}

fn all(n: usize) -> Vec<bool> {
    vec![true; n]
}

// The example used throughout:
//
//   sim            obs
//   . . . .        . . . .      (north, j = 3)
//   . X X .        X X X .
//   . X X X        . X X .
//   . . X .        . . . .      (south, j = 0)
//
// sim = {(1,2),(2,2),(1,1),(2,1),(3,1),(2,0)} (6 cells), obs = {(0,2),(1,2),(2,2),(1,1),(2,1)}
// (5 cells). TP = {(1,2),(2,2),(1,1),(2,1)} = 4, FP = {(3,1),(2,0)} = 2, FN = {(0,2)} = 1,
// TN = 16 − 4 − 2 − 1 = 9.
fn example() -> (Vec<bool>, Vec<bool>) {
    let sim = mask([". . . .", ". X X .", ". X X X", ". . X ."]);
    let obs = mask([". . . .", "X X X .", ". X X .", ". . . ."]);
    (sim, obs)
}

// ------------------------------------------------------------------------------------------
// Hard confusion and scores
// ------------------------------------------------------------------------------------------

#[test]
fn mask_helper_puts_row_zero_south() {
    let m = mask([
        "X . . .", // north
        ". . . .", ". . . .", ". . . X", // south
    ]);
    let g = GridGeom::new(4, 4, 0.0, 0.0, 1.0);
    assert!(m[g.idx(0, 3)] && m[g.idx(3, 0)]);
    assert_eq!(m.iter().filter(|b| **b).count(), 2);
}

#[test]
fn confusion_counts_by_hand() {
    let (sim, obs) = example();
    let c = confusion(&sim, &obs, &all(16));
    assert_eq!(
        c,
        Confusion {
            tp: 4,
            fp: 2,
            fn_: 1,
            tn: 9
        }
    );
    assert_eq!((c.total(), c.simulated(), c.observed()), (16, 6, 5));
    // Cells of 5 m × 5 m = 25 m²: TP 100 m², FP 50, FN 25, TN 225.
    let a = c.areas_m2(25.0);
    assert_eq!(
        (a.tp_m2, a.fp_m2, a.fn_m2, a.tn_m2),
        (100.0, 50.0, 25.0, 225.0)
    );
}

#[test]
fn scores_by_hand() {
    let (sim, obs) = example();
    let c = confusion(&sim, &obs, &all(16));
    // CSI = 4 / (4 + 2 + 1) = 4/7.
    assert_relative_eq!(c.csi(), 4.0 / 7.0, epsilon = 1e-15);
    // TPR = 4 / (4 + 1) = 0.8.
    assert_relative_eq!(c.tpr(), 0.8, epsilon = 1e-15);
    // FPR = 2 / (2 + 9) = 2/11.
    assert_relative_eq!(c.fpr(), 2.0 / 11.0, epsilon = 1e-15);
    // HSS = 2(4·9 − 2·1) / ((4+1)(1+9) + (4+2)(2+9)) = 2·34 / (50 + 66) = 68/116 = 17/29.
    assert_relative_eq!(c.hss(), 17.0 / 29.0, epsilon = 1e-15);
    // D2PC = √((1 − 0.8)² + (2/11)²) = √(0.04 + 4/121) = √0.0730578… = 0.270292…
    assert_relative_eq!(c.d2pc(), (0.04f64 + 4.0 / 121.0).sqrt(), epsilon = 1e-15);
    assert_relative_eq!(c.d2pc(), 0.270292, epsilon = 1e-6);
    // FoC = (4 + 2) / (4 + 1) = 1.2 (over-predicts by 20 %).
    assert_relative_eq!(c.foc().unwrap(), 1.2, epsilon = 1e-15);
}

#[test]
fn domain_restricts_the_counts() {
    let (sim, obs) = example();
    // Leave out the west column (drops FN (0,2)) and the south row (drops FP (2,0)):
    //   . X X X
    //   . X X X
    //   . X X X
    //   . . . .
    let domain = mask([". X X X", ". X X X", ". X X X", ". . . ."]);
    let c = confusion(&sim, &obs, &domain);
    // 9 domain cells: TP 4, FP {(3,1)} = 1, FN 0, TN 9 − 5 = 4.
    assert_eq!(
        c,
        Confusion {
            tp: 4,
            fp: 1,
            fn_: 0,
            tn: 4
        }
    );
    // CSI = 4/5, TPR = 1, FPR = 1/5, D2PC = 0.2, FoC = 5/4.
    // HSS = 2(16 − 0) / (4·4 + 5·5) = 32/41.
    assert_relative_eq!(c.csi(), 0.8, epsilon = 1e-15);
    assert_eq!(c.tpr(), 1.0);
    assert_relative_eq!(c.fpr(), 0.2, epsilon = 1e-15);
    assert_relative_eq!(c.d2pc(), 0.2, epsilon = 1e-15);
    assert_relative_eq!(c.foc().unwrap(), 1.25, epsilon = 1e-15);
    assert_relative_eq!(c.hss(), 32.0 / 41.0, epsilon = 1e-15);
}

#[test]
fn perfect_and_opposite_masks() {
    let (_, obs) = example();
    let c = confusion(&obs, &obs, &all(16));
    assert_eq!(
        (c.csi(), c.tpr(), c.fpr(), c.hss(), c.d2pc(), c.foc()),
        (1.0, 1.0, 0.0, 1.0, 0.0, Some(1.0))
    );
    // The complement: TP 0, FP 11, FN 5, TN 0. CSI 0, TPR 0, FPR 1, D2PC √2,
    // HSS = 2(0 − 55) / (5·5 + 11·11) = −110/146, FoC = 11/5.
    let not: Vec<bool> = obs.iter().map(|b| !b).collect();
    let c = confusion(&not, &obs, &all(16));
    assert_eq!((c.csi(), c.tpr(), c.fpr()), (0.0, 0.0, 1.0));
    assert_relative_eq!(c.d2pc(), 2f64.sqrt(), epsilon = 1e-15);
    assert_relative_eq!(c.hss(), -110.0 / 146.0, epsilon = 1e-15);
    assert_relative_eq!(c.foc().unwrap(), 2.2, epsilon = 1e-15);
}

#[test]
fn zero_denominator_conventions() {
    let none = vec![false; 16];
    let (sim, obs) = example();
    let check_finite = |c: &Confusion| {
        for v in [c.csi(), c.tpr(), c.fpr(), c.hss(), c.d2pc()] {
            assert!(v.is_finite(), "{c:?}: {v}");
        }
    };

    // Nothing simulated, nothing observed: every denominator with TP+FP+FN is 0 → perfect.
    let c = confusion(&none, &none, &all(16));
    check_finite(&c);
    assert_eq!(
        (c.csi(), c.tpr(), c.fpr(), c.hss(), c.d2pc(), c.foc()),
        (1.0, 1.0, 0.0, 1.0, 0.0, Some(1.0))
    );

    // Empty domain: all counts 0, the same conventions.
    let c = confusion(&sim, &obs, &none);
    assert_eq!(c, Confusion::default());
    assert_eq!(
        (c.csi(), c.tpr(), c.fpr(), c.hss(), c.d2pc(), c.foc()),
        (1.0, 1.0, 0.0, 1.0, 0.0, Some(1.0))
    );

    // Nothing observed, 6 cells simulated: TP 0, FP 6, FN 0, TN 10.
    // CSI = 0/6 = 0; TPR = 0/0 → 1 (nothing to miss); FPR = 6/16; HSS = 2(0 − 0)/(0 + 6·16) = 0;
    // D2PC = FPR = 0.375; FoC = 6/0 → None.
    let c = confusion(&sim, &none, &all(16));
    check_finite(&c);
    assert_eq!((c.csi(), c.tpr(), c.hss(), c.foc()), (0.0, 1.0, 0.0, None));
    assert_relative_eq!(c.fpr(), 0.375, epsilon = 1e-15);
    assert_relative_eq!(c.d2pc(), 0.375, epsilon = 1e-15);

    // Nothing simulated, 5 observed: TP 0, FP 0, FN 5, TN 11.
    // CSI 0, TPR 0, FPR 0, HSS = 0/(5·16 + 0) = 0, D2PC 1, FoC 0.
    let c = confusion(&none, &obs, &all(16));
    assert_eq!(
        (c.csi(), c.tpr(), c.fpr(), c.hss(), c.d2pc(), c.foc()),
        (0.0, 0.0, 0.0, 0.0, 1.0, Some(0.0))
    );

    // Whole domain observed and simulated: FP + TN = 0 → FPR 0; HSS denominator
    // (16)(0) + (16)(0) = 0 → 1.
    let c = confusion(&all(16), &all(16), &all(16));
    assert_eq!((c.fpr(), c.hss(), c.d2pc(), c.csi()), (0.0, 1.0, 0.0, 1.0));

    // Whole domain observed, half simulated: TP 8, FN 8, FP = TN = 0: FPR 0/0 → 0, HSS 0/(16·8) = 0.
    let half: Vec<bool> = (0..16).map(|k| k < 8).collect();
    let c = confusion(&half, &all(16), &all(16));
    assert_eq!((c.fpr(), c.hss(), c.tpr(), c.csi()), (0.0, 0.0, 0.5, 0.5));
}

#[test]
fn mismatched_grids_are_an_error_not_a_panic() {
    let (sim, obs) = example();
    assert_eq!(
        check_same_len(16, 15, 16),
        Err(MetricError::LengthMismatch {
            sim: 16,
            obs: 15,
            domain: 16
        })
    );
    let r = MetricReport::from_masks(&sim, &obs[..15], &all(16), 1.0);
    assert!(matches!(r, Err(MetricError::LengthMismatch { .. })));
    let r = MetricReport::from_masks(&sim, &obs, &all(16), 0.0);
    assert!(matches!(r, Err(MetricError::InvalidCellArea(_))));
    // The unchecked counter does not panic either: it counts the common prefix.
    assert_eq!(confusion(&sim, &obs[..15], &all(16)).total(), 15);
}

// ------------------------------------------------------------------------------------------
// Soft metrics
// ------------------------------------------------------------------------------------------

#[test]
fn logistic_is_stable_and_membership_conventions() {
    assert_eq!(logistic(0.0), 0.5);
    assert_eq!(logistic(f64::INFINITY), 1.0);
    assert_eq!(logistic(f64::NEG_INFINITY), 0.0);
    assert_eq!(logistic(f64::NAN), 0.0);
    assert!(logistic(-800.0) >= 0.0 && logistic(800.0) == 1.0);
    assert_relative_eq!(logistic(1.0) + logistic(-1.0), 1.0, epsilon = 1e-15);

    let lin = SoftThreshold::linear(1.0, 0.5).unwrap();
    // σ((2 − 1)/0.5) = σ(2) = 1/(1 + e^−2) = 0.880797…
    assert_relative_eq!(lin.membership(2.0), 0.880797, epsilon = 1e-6);
    assert_eq!(lin.membership(1.0), 0.5);
    assert_eq!(lin.membership(f64::NAN), 0.0);

    let log = SoftThreshold::log(10.0, 0.5).unwrap();
    // σ((ln 100 − ln 10)/0.5) = σ(2 ln 10) = σ(4.60517) = 0.990099… (= 100/101).
    assert_relative_eq!(log.membership(100.0), 100.0 / 101.0, epsilon = 1e-12);
    assert_eq!(log.membership(10.0), 0.5);
    assert_eq!(log.membership(0.0), 0.0);
    assert_eq!(log.membership(-3.0), 0.0);

    // Width 0 is the hard test `v > thr`.
    let hard = SoftThreshold::linear(1.0, 0.0).unwrap();
    assert_eq!(
        (
            hard.membership(1.0),
            hard.membership(1.0 + 1e-12),
            hard.hard(1.0)
        ),
        (0.0, 1.0, false)
    );

    for bad in [
        SoftThreshold::linear(f64::NAN, 1.0),
        SoftThreshold::linear(1.0, -1.0),
        SoftThreshold::linear(1.0, f64::INFINITY),
        SoftThreshold::log(0.0, 1.0),
        SoftThreshold::log(-1.0, 1.0),
    ] {
        assert!(matches!(bad, Err(MetricError::InvalidSoftThreshold(_))));
    }
}

#[test]
fn soft_counts_of_crisp_memberships_are_the_hard_counts() {
    let (sim, obs) = example();
    let m: Vec<f64> = sim.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
    let s = soft_confusion(&m, &obs, &all(16));
    assert_eq!((s.tp, s.fp, s.fn_, s.tn), (4.0, 2.0, 1.0, 9.0));
    let c = confusion(&sim, &obs, &all(16));
    assert_eq!(
        (s.csi(), s.tpr(), s.fpr(), s.hss(), s.d2pc(), s.foc()),
        (c.csi(), c.tpr(), c.fpr(), c.hss(), c.d2pc(), c.foc())
    );
}

#[test]
fn soft_counts_by_hand() {
    // Memberships 0.5 on all six simulated cells, 0 elsewhere:
    // TP = 4·0.5 = 2, FP = 2·0.5 = 1, FN = 1 + 4·0.5 = 3, TN = 9 + 2·0.5 = 10 (sum 16).
    // Soft CSI = 2 / (2 + 1 + 3) = 1/3.
    let (sim, obs) = example();
    let m: Vec<f64> = sim.iter().map(|&b| if b { 0.5 } else { 0.0 }).collect();
    let s = soft_confusion(&m, &obs, &all(16));
    assert_eq!((s.tp, s.fp, s.fn_, s.tn), (2.0, 1.0, 3.0, 10.0));
    assert_relative_eq!(s.csi(), 1.0 / 3.0, epsilon = 1e-15);
    // Out-of-range and NaN memberships are clamped (NaN as 0).
    let wild: Vec<f64> = sim
        .iter()
        .map(|&b| if b { 7.0 } else { f64::NAN })
        .collect();
    let s = soft_confusion(&wild, &obs, &all(16));
    assert_eq!((s.tp, s.fp, s.fn_, s.tn), (4.0, 2.0, 1.0, 9.0));
    // Empty: soft CSI convention 1, as the hard one.
    let s = soft_confusion(&[0.0; 16], &[false; 16], &all(16));
    assert_eq!((s.csi(), s.hss(), s.d2pc()), (1.0, 1.0, 0.0));
}

/// A field on the 4×4 grid whose cells all differ and none sits at the threshold 0.
fn ramp_field(shift: f64) -> Vec<f64> {
    let g = GridGeom::new(4, 4, 0.0, 0.0, 1.0);
    let mut f = vec![0.0; 16];
    for j in 0..4 {
        for i in 0..4 {
            // Decreasing eastwards, slightly northwards; values −i − 0.1 j + 0.05 + shift.
            f[g.idx(i, j)] = shift + 0.05 - i as f64 - 0.1 * j as f64;
        }
    }
    f
}

#[test]
fn soft_csi_tends_to_hard_csi_as_width_goes_to_zero() {
    let (_, obs) = example();
    for shift in [0.3, 1.2, 1.7, 2.5] {
        let field = ramp_field(shift);
        let hard_mask = SoftThreshold::linear(0.0, 0.0).unwrap().hard_mask(&field);
        let hard = confusion(&hard_mask, &obs, &all(16)).csi();
        let mut last = f64::INFINITY;
        for w in [1.0, 0.1, 1e-2, 1e-3, 1e-4] {
            let soft = soft_csi(
                &field,
                &SoftThreshold::linear(0.0, w).unwrap(),
                &obs,
                &all(16),
            );
            let err = (soft - hard).abs();
            assert!(err <= last + 1e-15, "shift {shift}, w {w}: {err} > {last}");
            last = err;
        }
        // The nearest cell is 0.05 from the threshold: at w = 1e-4 the error is ~e^(−500).
        assert!(last < 1e-12, "shift {shift}: {last}");
        // w = 0 is the hard CSI exactly.
        let exact = soft_csi(
            &field,
            &SoftThreshold::linear(0.0, 0.0).unwrap(),
            &obs,
            &all(16),
        );
        assert_eq!(exact, hard);
    }
}

#[test]
fn soft_csi_is_continuous_and_unimodal_when_a_field_is_shifted() {
    // Observed: the two west columns, i ∈ {0, 1}:
    //   X X . .
    //   X X . .
    //   X X . .
    //   X X . .
    // The ramp field is > 0 at column i (row j) when shift > i + 0.1 j − 0.05, so the hard mask
    // is exactly the two west columns for shift ∈ (1.25, 1.95]. Shifting the field up grows the
    // simulated area eastwards: the soft CSI rises while the front approaches the observed edge
    // and falls beyond it.
    let obs = mask(["X X . .", "X X . .", "X X . .", "X X . ."]);
    let soft = SoftThreshold::linear(0.0, 0.2).unwrap();
    let dc = 1e-3;
    let shifts: Vec<f64> = (0..=6000).map(|k| -1.0 + k as f64 * dc).collect();
    let csi: Vec<f64> = shifts
        .iter()
        .map(|&c| soft_csi(&ramp_field(c), &soft, &obs, &all(16)))
        .collect();
    let hard: Vec<f64> = shifts
        .iter()
        .map(|&c| confusion(&soft.hard_mask(&ramp_field(c)), &obs, &all(16)).csi())
        .collect();
    // Continuity: each cell's membership changes by at most dc/(4w) per step, so the soft CSI
    // by O(dc/w) (here ≤ 1e-2); the hard CSI jumps by ≥ 1/16 somewhere.
    let max_soft_jump = csi
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max);
    let max_hard_jump = hard
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max);
    assert!(max_soft_jump < 1e-2, "{max_soft_jump}");
    assert!(max_hard_jump >= 1.0 / 16.0, "{max_hard_jump}");
    // Unimodal: strictly increasing up to the maximum, strictly decreasing after it.
    let k_max = (0..csi.len())
        .max_by(|&a, &b| csi[a].total_cmp(&csi[b]))
        .unwrap();
    assert!(csi[..=k_max].windows(2).all(|w| w[1] > w[0]));
    assert!(csi[k_max..].windows(2).all(|w| w[1] < w[0]));
    // And the maximum lies where the hard mask matches the observation.
    let c_max = shifts[k_max];
    assert!(c_max > 1.25 && c_max <= 1.95, "argmax at {c_max}");
    assert_eq!(hard[k_max], 1.0);
}

/// A synthetic circular "pressure field" on a 41 × 41 grid of 1 m cells centred on the origin:
/// p(ρ) = p_thr·exp(k(1 − ρ/R)), which crosses the threshold p_thr at ρ = R.
fn disc_pressure_kpa(radius_m: f64) -> (GridGeom, Vec<f64>) {
    let g = GridGeom::new(41, 41, -20.5, -20.5, 1.0);
    let (p_thr, k) = (1.0, 3.0);
    let mut p = vec![0.0; g.len()];
    for j in 0..g.nrows {
        for i in 0..g.ncols {
            let (x, y) = g.center(i, j);
            let rho = (x * x + y * y).sqrt();
            p[g.idx(i, j)] = p_thr * (k * (1.0 - rho / radius_m)).exp();
        }
    }
    (g, p)
}

#[test]
fn soft_csi_guides_an_optimiser_where_hard_csi_stalls() {
    // Observed: the disc of radius R0 = 10.25 m (cell centres with ρ ≤ R0). The nearest cell
    // radii are √104 = 10.198 (inside) and √106 = 10.296 (outside): any R in [10.198, 10.296)
    // reproduces the disc exactly.
    let r0 = 10.25;
    let (g, _) = disc_pressure_kpa(r0);
    let mut obs = vec![false; g.len()];
    for j in 0..g.nrows {
        for i in 0..g.ncols {
            let (x, y) = g.center(i, j);
            obs[g.idx(i, j)] = (x * x + y * y).sqrt() <= r0;
        }
    }
    let domain = all(g.len());
    // Log-scale membership around 1 kPa, w = 0.1: ≈ ±10 % in pressure, and since
    // ln p − ln p_thr = k(1 − ρ/R), a transition of w·R/k ≈ 0.33 m in ρ here.
    let soft = SoftThreshold::log(1.0, 0.1).unwrap();

    // Scan R from 7 to 14 m in steps of 0.02 m (a simplex step of an optimiser).
    let dr = 0.02;
    let radii: Vec<f64> = (0..=350).map(|k| 7.0 + k as f64 * dr).collect();
    let (mut hard, mut softv) = (Vec::new(), Vec::new());
    for &r in &radii {
        let (_, p) = disc_pressure_kpa(r);
        hard.push(confusion(&soft.hard_mask(&p), &obs, &domain).csi());
        softv.push(soft_csi(&p, &soft, &obs, &domain));
    }
    let zero_steps = |v: &[f64]| v.windows(2).filter(|w| w[1] == w[0]).count();
    let steps = radii.len() - 1;
    // Hard CSI: piecewise constant — a cell flips only when R passes a cell radius √(a² + b²),
    // so most finite-difference steps see no change at all.
    let hard_flat = zero_steps(&hard);
    assert!(
        hard_flat * 2 > steps,
        "hard CSI flat on {hard_flat} of {steps} steps"
    );
    // Soft CSI: a non-zero finite difference on every step.
    assert_eq!(zero_steps(&softv), 0);
    let min_grad = softv
        .windows(2)
        .map(|w| ((w[1] - w[0]) / dr).abs())
        .fold(f64::INFINITY, f64::min);
    assert!(min_grad > 0.0, "{min_grad}");
    // Away from the optimum the soft gradient points to it: positive below, negative above.
    for (k, w) in softv.windows(2).enumerate() {
        if radii[k + 1] < r0 - 0.5 {
            assert!(w[1] > w[0], "R = {}", radii[k]);
        } else if radii[k] > r0 + 0.5 {
            assert!(w[1] < w[0], "R = {}", radii[k]);
        }
    }
    // Maximal at the true radius: inside the window [√104, √106) of exact reproduction.
    let k_max = (0..softv.len())
        .max_by(|&a, &b| softv[a].total_cmp(&softv[b]))
        .unwrap();
    let r_best = radii[k_max];
    eprintln!(
        "disc scan: hard CSI flat on {hard_flat}/{steps} steps; min |dCSI_soft/dR| = {min_grad:.3e} /m; \
         soft optimum R = {r_best:.2} m (true {r0}), hard CSI there {:.4}",
        hard[k_max]
    );
    assert!(
        r_best >= 104f64.sqrt() && r_best < 106f64.sqrt(),
        "soft CSI maximal at R = {r_best}"
    );
    assert_eq!(hard[k_max], 1.0);
}

// ------------------------------------------------------------------------------------------
// Runout
// ------------------------------------------------------------------------------------------

#[test]
fn runout_difference_and_projection() {
    // Sim 150 m, obs 140 m: +10 m (runs too far); the other way −10 m.
    assert_eq!(runout_difference(150.0, 140.0), 10.0);
    assert_eq!(runout_difference(140.0, 150.0), -10.0);

    // Thalweg east 100 m, then north 100 m. The observed tip at (103, 40) projects onto the
    // second leg at (100, 40): s = 100 + 40 = 140 m, offset 3 m.
    let th = Polyline {
        points: vec![(0.0, 0.0), (100.0, 0.0), (100.0, 100.0)],
    };
    let p = project_runout_point(&th, 103.0, 40.0).unwrap();
    assert_relative_eq!(p.s_m, 140.0, epsilon = 1e-12);
    assert_relative_eq!(p.offset_m, 3.0, epsilon = 1e-12);
    // Beyond the end: clamped to the last point, s = 200, offset √(5² + 20²) = √425.
    let p = project_runout_point(&th, 105.0, 120.0).unwrap();
    assert_relative_eq!(p.s_m, 200.0, epsilon = 1e-12);
    assert_relative_eq!(p.offset_m, 425f64.sqrt(), epsilon = 1e-12);
    // Degenerate thalwegs and points: None, not a panic or ∞.
    assert_eq!(project_runout_point(&Polyline::default(), 1.0, 1.0), None);
    let one = Polyline {
        points: vec![(0.0, 0.0)],
    };
    assert_eq!(project_runout_point(&one, 1.0, 1.0), None);
    assert_eq!(project_runout_point(&th, f64::NAN, 1.0), None);
}

#[test]
fn runout_of_a_mask_along_the_thalweg() {
    // Thalweg coordinate s = 10·i (m) along the columns, corridor = rows 1 and 2 (NaN elsewhere):
    //   NaN NaN NaN NaN
    //    0  10  20  30
    //    0  10  20  30
    //   NaN NaN NaN NaN
    let g = GridGeom::new(4, 4, 0.0, 0.0, 1.0);
    let mut s = vec![f64::NAN; 16];
    for j in 1..3 {
        for i in 0..4 {
            s[g.idx(i, j)] = 10.0 * i as f64;
        }
    }
    // The sim mask of the example reaches column 3 in row 1 (corridor) → 30 m; its (2,0) cell
    // is outside the corridor and does not count.
    let (sim, obs) = example();
    assert_eq!(runout_along_thalweg_m(&s, &sim), Some(30.0));
    // The observed mask reaches column 2 → 20 m; difference +10 m.
    let d = runout_difference(
        runout_along_thalweg_m(&s, &sim).unwrap(),
        runout_along_thalweg_m(&s, &obs).unwrap(),
    );
    assert_eq!(d, 10.0);
    // Only outside the corridor: None.
    let south = mask([". . . .", ". . . .", ". . . .", "X X X X"]);
    assert_eq!(runout_along_thalweg_m(&s, &south), None);
}

// ------------------------------------------------------------------------------------------
// Volume
// ------------------------------------------------------------------------------------------

#[test]
fn volume_log_ratio_by_hand() {
    // ln(2e5 / 1e5) = ln 2 = 0.693147…; ln(5e4 / 1e5) = −ln 2.
    assert_relative_eq!(
        volume_log_ratio(2e5, 1e5).unwrap(),
        2f64.ln(),
        epsilon = 1e-15
    );
    assert_relative_eq!(
        volume_log_ratio(5e4, 1e5).unwrap(),
        -2f64.ln(),
        epsilon = 1e-15
    );
    assert_eq!(volume_log_ratio(1e5, 1e5).unwrap(), 0.0);
    for (s, o) in [
        (0.0, 1e5),
        (-1.0, 1e5),
        (1e5, 0.0),
        (f64::NAN, 1e5),
        (1e5, f64::INFINITY),
    ] {
        let e = volume_log_ratio(s, o).unwrap_err();
        assert!(matches!(e, MetricError::NonPositiveVolume { .. }), "{e}");
        assert!(e.to_string().contains("positive"), "{e}");
    }
}

#[test]
fn volume_range_distance_by_hand() {
    // Observed (1–3)·10⁵ m³.
    let r = VolumeRange::new(1e5, 3e5).unwrap();
    // Inside (ends included): 0.
    for v in [1e5, 2e5, 3e5] {
        assert_eq!(volume_log_distance(v, &r).unwrap(), 0.0, "{v}");
    }
    // Below: ln(1e5 / 5e4) = ln 2. Above: ln(6e5 / 3e5) = ln 2; ln(3e6 / 3e5) = ln 10.
    assert_relative_eq!(
        volume_log_distance(5e4, &r).unwrap(),
        2f64.ln(),
        epsilon = 1e-15
    );
    assert_relative_eq!(
        volume_log_distance(6e5, &r).unwrap(),
        2f64.ln(),
        epsilon = 1e-15
    );
    assert_relative_eq!(
        volume_log_distance(3e6, &r).unwrap(),
        10f64.ln(),
        epsilon = 1e-14
    );
    // A point range is |ln ratio|.
    let p = VolumeRange::point(1e5).unwrap();
    assert_relative_eq!(
        volume_log_distance(5e4, &p).unwrap(),
        volume_log_ratio(5e4, 1e5).unwrap().abs(),
        epsilon = 1e-15
    );
    // Continuous at the ends: just outside is just above 0.
    let d = volume_log_distance(3e5 * (1.0 + 1e-9), &r).unwrap();
    assert!(d > 0.0 && d < 2e-9);
    // Errors.
    assert!(matches!(
        VolumeRange::new(3e5, 1e5),
        Err(MetricError::InvalidRange { .. })
    ));
    assert!(matches!(
        VolumeRange::new(0.0, 1e5),
        Err(MetricError::NonPositiveVolume { .. })
    ));
    assert!(matches!(
        volume_log_distance(0.0, &r),
        Err(MetricError::NonPositiveVolume { .. })
    ));
    let bad = VolumeRange {
        min_m3: 3e5,
        max_m3: 1e5,
    };
    assert!(volume_log_distance(2e5, &bad).is_err());
}

// ------------------------------------------------------------------------------------------
// Report and objective
// ------------------------------------------------------------------------------------------

fn example_report() -> MetricReport {
    let (sim, obs) = example();
    let m: Vec<f64> = sim.iter().map(|&b| if b { 0.5 } else { 0.0 }).collect();
    let soft = soft_confusion(&m, &obs, &all(16));
    MetricReport::from_masks(&sim, &obs, &all(16), 25.0)
        .unwrap()
        .with_label("mu=0.2")
        .with_soft(&soft)
        .with_runout(Some(150.0), 140.0)
        .with_volume(6e5, &VolumeRange::new(1e5, 3e5).unwrap())
        .unwrap()
}

#[test]
fn report_collects_every_metric() {
    let r = example_report();
    assert_eq!(
        (r.tp_cells, r.fp_cells, r.fn_cells, r.tn_cells),
        (4, 2, 1, 9)
    );
    // Areas with 25 m² cells: simulated 6·25 = 150, observed 5·25 = 125, overlap 100.
    assert_eq!(
        (r.sim_area_m2, r.obs_area_m2, r.tp_area_m2),
        (150.0, 125.0, 100.0)
    );
    assert_relative_eq!(r.csi, 4.0 / 7.0, epsilon = 1e-15);
    assert_relative_eq!(r.soft_csi.unwrap(), 1.0 / 3.0, epsilon = 1e-15);
    assert_eq!(r.runout_difference_m, Some(10.0));
    // Ratio against the geometric centre √(1e5·3e5) = 1.732e5: ln(6e5/1.732e5) = ln(2√3).
    assert_relative_eq!(
        r.volume_log_ratio.unwrap(),
        (2.0 * 3f64.sqrt()).ln(),
        epsilon = 1e-14
    );
    assert_relative_eq!(r.volume_log_distance.unwrap(), 2f64.ln(), epsilon = 1e-15);
    assert_eq!(r.objective, None);

    // No simulated runout, no deposit: recorded as missing, not NaN.
    let r = MetricReport::default()
        .with_runout(None, 140.0)
        .with_volume(0.0, &VolumeRange::point(1e5).unwrap())
        .unwrap();
    assert_eq!((r.runout_difference_m, r.obs_runout_m), (None, Some(140.0)));
    assert_eq!((r.volume_log_ratio, r.volume_log_distance), (None, None));
}

#[test]
fn report_serialises_to_json_and_csv() {
    let r = example_report();
    let j: serde_json::Value = serde_json::to_value(&r).unwrap();
    assert_eq!(j["label"], "mu=0.2");
    assert_eq!(j["tp_cells"], 4);
    assert_eq!(j["objective"], serde_json::Value::Null);
    let mut w = csv::Writer::from_writer(vec![]);
    w.serialize(&r).unwrap();
    w.serialize(MetricReport::default()).unwrap();
    let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    for col in [
        "label",
        "csi",
        "tpr",
        "fpr",
        "hss",
        "d2pc",
        "foc",
        "soft_csi",
        "runout_difference_m",
        "volume_log_distance",
        "objective",
    ] {
        assert!(header.split(',').any(|h| h == col), "{col} in {header}");
    }
    assert_eq!(lines.count(), 2);
}

#[test]
fn objective_by_hand() {
    let r = example_report();
    // Defaults: area 1 (soft), runout 1 / 100 m, volume 1, d2pc 0.
    // J = (1 − 1/3) + |10|/100 + ln 2 = 0.666667 + 0.1 + 0.693147 = 1.459814.
    let o = Objective::default();
    let j = o.value(&r).unwrap();
    assert_relative_eq!(j, 2.0 / 3.0 + 0.1 + 2f64.ln(), epsilon = 1e-14);
    assert_eq!(r.clone().with_objective(&o).unwrap().objective, Some(j));
    // Hard CSI and D2PC: J = 2(1 − 4/7) + 0.5·0.270292 = 0.857143 + 0.135146.
    let o = Objective {
        area: 2.0,
        soft_area: false,
        runout: 0.0,
        volume: 0.0,
        d2pc: 0.5,
        ..Objective::default()
    };
    assert_relative_eq!(
        o.value(&r).unwrap(),
        2.0 * 3.0 / 7.0 + 0.5 * (0.04f64 + 4.0 / 121.0).sqrt(),
        epsilon = 1e-14
    );
    // A perfect match scores 0.
    let (_, obs) = example();
    let perfect = MetricReport::from_masks(&obs, &obs, &all(16), 1.0)
        .unwrap()
        .with_runout(Some(140.0), 140.0)
        .with_volume(2e5, &VolumeRange::new(1e5, 3e5).unwrap())
        .unwrap();
    let hard = Objective {
        soft_area: false,
        d2pc: 1.0,
        ..Objective::default()
    };
    assert_eq!(hard.value(&perfect).unwrap(), 0.0);
}

#[test]
fn objective_missing_terms_and_bad_weights() {
    let (sim, obs) = example();
    let areas_only = MetricReport::from_masks(&sim, &obs, &all(16), 1.0).unwrap();
    // Default weights a soft CSI, a runout and a volume the report lacks: named in the error.
    let e = Objective::default().value(&areas_only).unwrap_err();
    assert!(matches!(e, MetricError::MissingTerm { weight: "area", .. }));
    let o = Objective {
        soft_area: false,
        ..Objective::default()
    };
    let e = o.value(&areas_only).unwrap_err();
    assert!(e.to_string().contains("runout = 0.0"), "{e}");
    // With the unobserved terms weighted 0 it evaluates: J = 1 − 4/7 = 3/7.
    let o = Objective {
        soft_area: false,
        runout: 0.0,
        volume: 0.0,
        ..Objective::default()
    };
    assert_relative_eq!(o.value(&areas_only).unwrap(), 3.0 / 7.0, epsilon = 1e-15);
    for bad in [
        Objective {
            area: -1.0,
            ..o.clone()
        },
        Objective {
            volume: f64::NAN,
            ..o.clone()
        },
        Objective {
            runout_scale_m: 0.0,
            ..o.clone()
        },
    ] {
        assert!(matches!(
            bad.value(&areas_only),
            Err(MetricError::InvalidObjective(_))
        ));
    }
}

#[test]
fn objective_reads_from_toml_with_defaults_and_rejects_unknown_keys() {
    let o: Objective = toml::from_str("").unwrap();
    assert_eq!(o, Objective::default());
    let o: Objective =
        toml::from_str("runout = 0.0\nrunout_scale_m = 50.0\nsoft_area = false").unwrap();
    assert_eq!(
        (o.runout, o.runout_scale_m, o.soft_area, o.area),
        (0.0, 50.0, false, 1.0)
    );
    let e = toml::from_str::<Objective>("runnout = 1.0").unwrap_err();
    assert!(e.to_string().contains("runnout"), "{e}");
    let v: VolumeRange = toml::from_str("min_m3 = 1e5\nmax_m3 = 3e5").unwrap();
    assert_eq!(v, VolumeRange::new(1e5, 3e5).unwrap());
    let s: SoftThreshold = toml::from_str("threshold = 1.0\nwidth = 0.3\nscale = \"log\"").unwrap();
    assert_eq!(s, SoftThreshold::log(1.0, 0.3).unwrap());
}
