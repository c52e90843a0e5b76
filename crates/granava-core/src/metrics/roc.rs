//! The ROC curve and AUROC of a probability map against an observed outline, with the
//! interval that the members' Monte Carlo error gives them. Pure functions on grids.
//!
//! # The curve
//!
//! A map made from N members holds at most N + 1 values, the levels k/N. Inside the evaluation
//! domain each cell is either observed-affected (a positive) or not (a negative). For each
//! distinct level t present in the domain, a cell is called affected when its probability is
//! ≥ t; the curve's point at t is TPR(t) = #{positives with p ≥ t} / #positives and
//! FPR(t) = #{negatives with p ≥ t} / #negatives. AUROC is the trapezoid-rule area under the
//! points sorted by falling threshold, with (0, 0) and (1, 1) included. Over every distinct
//! level it equals the Mann–Whitney statistic P(p₊ > p₋) + ½ P(p₊ = p₋) of a random positive
//! and negative cell (ties count one half), which the tests count pair by pair.
//!
//! # The interval: a parametric bootstrap of the members' Monte Carlo error
//!
//! A cell's probability k/N is an estimate from N members. Replicate b redraws every cell's
//! count independently, k* ~ Binomial(N, k/N), and computes the curve (at the original
//! thresholds) and the AUROC (over its own levels) of the redrawn map. The interval is the
//! estimate plus the replicates' deviations from their mean at their 5th and 95th
//! percentiles (linear interpolation between order statistics), within [0, 1]: the spread
//! the score would show over reruns with N other members. Centred on the estimate because
//! the redrawn maps carry the Monte Carlo noise twice and score lower than the map itself
//! (noise blurs the ranking of the cells); that offset, the replicates' mean minus the
//! estimate, estimates the estimate's own bias, and is reported apart. The curve depends only on how many cells of each class hold each level, so
//! cells are drawn per group of (class, level): a group of m cells at level k takes m draws
//! of Binomial(N, k/N) when m is small, else one multinomial of m over the binomial's
//! probabilities (its counts by conditional binomials over the levels within 12 standard
//! deviations of N·k/N, where all but < 10⁻³⁰ of the mass lies) — the same distribution as
//! m separate draws, for the cost of at most ~25√N draws. Levels 0 and N redraw to
//! themselves. Replicate b's random stream is `sampling::item_rng(seed, ROC_STREAM, b)`, so
//! the interval depends only on (map, outline, N, B, seed), never on the thread count.
//!
//! What it does not cover: cells are redrawn independently, whereas one member reaches many
//! cells together (a long runout raises a whole tongue), and a cell at p̂ = 0 or 1 never
//! changes; the interval is the Monte Carlo error of the per-cell estimates, not the model's
//! error, nor the uncertainty of the outline.

use rand::rngs::StdRng;
use rand_distr::{Binomial, Distribution};
use rayon::prelude::*;

use super::MetricError;
use crate::sampling::item_rng;

/// The stream of [`item_rng`] the bootstrap's replicates draw from (distinct from every
/// other user of `item_rng` under one seed).
pub const ROC_STREAM: u64 = 0x524f_4321;

/// Level of the bootstrap interval: the 5th to the 95th percentile of the replicates.
pub const ROC_LEVEL: f64 = 0.90;

/// The cells of the evaluation domain by class and level: `positive[k]` observed-affected
/// cells and `negative[k]` observed-unaffected cells hold the probability k / `members`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LevelCounts {
    /// N: the members the map was counted over.
    pub members: u64,
    /// Observed-affected cells per level k = 0..=N.
    pub positive: Vec<u64>,
    /// Observed-unaffected cells per level k = 0..=N.
    pub negative: Vec<u64>,
}

/// One point of the curve: at threshold k/N, the share of each class with p ≥ k/N.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RocPoint {
    /// k: cells with p ≥ k/N are called affected.
    pub level: u64,
    /// k/N.
    pub threshold: f64,
    /// True-positive rate (hit rate) among the observed-affected cells.
    pub tpr: f64,
    /// False-positive rate among the observed-unaffected cells of the domain.
    pub fpr: f64,
}

/// The bootstrap interval of a curve and its AUROC.
#[derive(Clone, Debug, PartialEq)]
pub struct RocBand {
    /// B: the replicates.
    pub replicates: usize,
    pub seed: u64,
    /// [`ROC_LEVEL`].
    pub level: f64,
    /// AUROC's interval.
    pub auroc: (f64, f64),
    /// The replicates' mean AUROC: below the estimate by about the estimate's bias (the
    /// Monte Carlo noise of N members lowers a map's AUROC).
    pub auroc_mean: f64,
    /// Per point of the curve, in its order: TPR's and FPR's intervals.
    pub tpr: Vec<(f64, f64)>,
    pub fpr: Vec<(f64, f64)>,
}

impl LevelCounts {
    /// Counts the cells `c` with `domain[c]` and a finite `p[c]` by class (`observed[c]`) and
    /// level. Every such value must be k/N for an integer k in 0..=N (within 0.05 of an
    /// integer once multiplied by N: the maps are written as f32, whose rounding moves k/N
    /// by far less); the error names the first cell (row-major, row 0 at the south) that is
    /// not.
    pub fn from_map(
        p: &[f64],
        observed: &[bool],
        domain: &[bool],
        members: u64,
    ) -> Result<LevelCounts, MetricError> {
        super::check_same_len(p.len(), observed.len(), domain.len())?;
        if members == 0 {
            return Err(MetricError::NoMembers);
        }
        let n = members as usize;
        let mut c = LevelCounts {
            members,
            positive: vec![0; n + 1],
            negative: vec![0; n + 1],
        };
        for (cell, ((&v, &o), &d)) in p.iter().zip(observed).zip(domain).enumerate() {
            if !d || !v.is_finite() {
                continue;
            }
            let k = (v * members as f64).round();
            if !(0.0..=members as f64).contains(&k) || (v * members as f64 - k).abs() > 0.05 {
                return Err(MetricError::NotALevel {
                    cell,
                    value: v,
                    members,
                });
            }
            let class = if o { &mut c.positive } else { &mut c.negative };
            class[k as usize] += 1;
        }
        Ok(c)
    }

    /// Observed-affected cells in the domain.
    pub fn n_positive(&self) -> u64 {
        self.positive.iter().sum()
    }

    /// Observed-unaffected cells in the domain.
    pub fn n_negative(&self) -> u64 {
        self.negative.iter().sum()
    }

    /// `Ok` when both classes have cells (neither rate is defined otherwise).
    pub fn check_classes(&self) -> Result<(), MetricError> {
        let (pos, neg) = (self.n_positive(), self.n_negative());
        if pos == 0 || neg == 0 {
            return Err(MetricError::OneClass {
                positive: pos,
                negative: neg,
            });
        }
        Ok(())
    }
}

/// The curve at every distinct level present in the domain, highest threshold first (so
/// TPR and FPR rise along it); the lowest level present gives (1, 1).
pub fn roc_curve(c: &LevelCounts) -> Vec<RocPoint> {
    let levels: Vec<u64> = (0..=c.members)
        .rev()
        .filter(|&k| c.positive[k as usize] + c.negative[k as usize] > 0)
        .collect();
    rates_at(c, &levels)
}

/// TPR and FPR at the thresholds k/N of `levels` (descending).
fn rates_at(c: &LevelCounts, levels: &[u64]) -> Vec<RocPoint> {
    let (np, nn) = (c.n_positive() as f64, c.n_negative() as f64);
    let rate = |x: u64, n: f64| if n > 0.0 { x as f64 / n } else { 0.0 };
    // Cells with p ≥ k/N, accumulated from the top level down.
    let (mut sp, mut sn) = (0u64, 0u64);
    let mut top = c.members + 1;
    let mut out = Vec::with_capacity(levels.len());
    for &k in levels {
        while top > k {
            top -= 1;
            sp += c.positive[top as usize];
            sn += c.negative[top as usize];
        }
        out.push(RocPoint {
            level: k,
            threshold: k as f64 / c.members as f64,
            tpr: rate(sp, np),
            fpr: rate(sn, nn),
        });
    }
    out
}

/// The trapezoid-rule area under `points` (in rising FPR order, as [`roc_curve`] gives them),
/// with (0, 0) before them and (1, 1) after them.
pub fn auroc(points: &[RocPoint]) -> f64 {
    let mut prev = (0.0, 0.0);
    let mut area = 0.0;
    for (x, y) in points.iter().map(|p| (p.fpr, p.tpr)).chain([(1.0, 1.0)]) {
        area += (x - prev.0) * (y + prev.1) / 2.0;
        prev = (x, y);
    }
    area
}

/// The bootstrap interval ([`ROC_LEVEL`]) of the curve `points` of `c` and of its AUROC over
/// `replicates` replicates seeded by `seed` (see the module documentation).
pub fn bootstrap(
    c: &LevelCounts,
    points: &[RocPoint],
    replicates: usize,
    seed: u64,
) -> Result<RocBand, MetricError> {
    if replicates < 2 {
        return Err(MetricError::FewReplicates(replicates));
    }
    let levels: Vec<u64> = points.iter().map(|p| p.level).collect();
    let draws = Redraw::new(c)?;
    // Collected in replicate order: each depends only on (seed, b), whatever thread ran it.
    let reps: Vec<(f64, Vec<RocPoint>)> = (0..replicates as u64)
        .into_par_iter()
        .map(|b| {
            let star = draws.replicate(&mut item_rng(seed, ROC_STREAM, b));
            (auroc(&roc_curve(&star)), rates_at(&star, &levels))
        })
        .collect();
    let column = |i: usize, f: fn(&RocPoint) -> f64| -> (f64, f64) {
        centred_interval(reps.iter().map(|r| f(&r.1[i])).collect(), f(&points[i])).0
    };
    let (auroc_band, auroc_mean) =
        centred_interval(reps.iter().map(|r| r.0).collect(), auroc(points));
    Ok(RocBand {
        replicates,
        seed,
        level: ROC_LEVEL,
        auroc: auroc_band,
        auroc_mean,
        tpr: (0..levels.len()).map(|i| column(i, |p| p.tpr)).collect(),
        fpr: (0..levels.len()).map(|i| column(i, |p| p.fpr)).collect(),
    })
}

/// The interval of a rate or AUROC `estimate` from its replicates `v`: the estimate plus the
/// replicates' deviations from their mean at the [`ROC_LEVEL`] percentiles, within [0, 1];
/// and the replicates' mean.
///
/// Why centred: a redrawn map is the map plus a second dose of Monte Carlo noise, which
/// blurs the ranking of the cells, so the replicates' scores lie below the estimate by about
/// the estimate's own bias (with 12 members their whole 90 % range can miss it). Their spread
/// is the spread of the score over reruns of the ensemble with other members; their offset
/// is reported apart (`RocBand::auroc_mean`).
fn centred_interval(mut v: Vec<f64>, estimate: f64) -> ((f64, f64), f64) {
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    v.sort_by(f64::total_cmp);
    let lo = (1.0 - ROC_LEVEL) / 2.0;
    let shift = |q: f64| (quantile_sorted(&v, q) - mean + estimate).clamp(0.0, 1.0);
    ((shift(lo), shift(1.0 - lo)), mean)
}

/// The q-quantile of sorted values, interpolating linearly between order statistics
/// (Hyndman & Fan type 7, the default of R and NumPy).
fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let h = (v.len() - 1) as f64 * q;
    let (i, f) = (h.floor() as usize, h - h.floor());
    let j = (i + 1).min(v.len() - 1);
    v[i] + f * (v[j] - v[i])
}

/// Below this many cells a group is redrawn cell by cell; above, by one multinomial.
const CELL_BY_CELL_MAX: u64 = 64;

/// Standard deviations either side of the mean over which a group's multinomial is drawn.
const WINDOW_SD: f64 = 12.0;

/// One group of cells of a class at one level, and how to redraw it.
struct Group {
    positive: bool,
    cells: u64,
    /// Binomial(N, k/N); None at k = 0 or N (redraws to itself).
    binomial: Option<Binomial>,
    level: u64,
    /// For a multinomial draw: the first level of the window and the binomial's
    /// probabilities over the window, renormalised.
    first: u64,
    pmf: Vec<f64>,
}

/// What a replicate redraws: every (class, level) group of a map.
struct Redraw {
    members: u64,
    groups: Vec<Group>,
}

impl Redraw {
    fn new(c: &LevelCounts) -> Result<Redraw, MetricError> {
        let n = c.members;
        let mut groups = Vec::new();
        for (positive, counts) in [(true, &c.positive), (false, &c.negative)] {
            for (k, &cells) in counts.iter().enumerate().filter(|(_, m)| **m > 0) {
                let k = k as u64;
                let p = k as f64 / n as f64;
                let binomial = if k == 0 || k == n {
                    None
                } else {
                    Some(Binomial::new(n, p).map_err(|e| MetricError::Draw(e.to_string()))?)
                };
                let (first, pmf) = if binomial.is_some() && cells > CELL_BY_CELL_MAX {
                    window_pmf(n, p)
                } else {
                    (0, Vec::new())
                };
                groups.push(Group {
                    positive,
                    cells,
                    binomial,
                    level: k,
                    first,
                    pmf,
                });
            }
        }
        Ok(Redraw { members: n, groups })
    }

    /// One replicate: the redrawn map's counts per class and level.
    fn replicate(&self, rng: &mut StdRng) -> LevelCounts {
        let n = self.members as usize;
        let mut star = LevelCounts {
            members: self.members,
            positive: vec![0; n + 1],
            negative: vec![0; n + 1],
        };
        for g in &self.groups {
            let out = if g.positive {
                &mut star.positive
            } else {
                &mut star.negative
            };
            match &g.binomial {
                None => out[g.level as usize] += g.cells,
                Some(b) if g.pmf.is_empty() => {
                    for _ in 0..g.cells {
                        out[b.sample(rng) as usize] += 1;
                    }
                }
                Some(_) => multinomial(rng, g.cells, &g.pmf, &mut out[g.first as usize..]),
            }
        }
        star
    }
}

/// Binomial(n, p)'s probabilities over the levels within [`WINDOW_SD`] standard deviations
/// of its mean, renormalised to sum to 1, and the window's first level. Computed in log space
/// (ln C(n, j) by `ln_gamma`-free recurrence from the mode) so that large n neither
/// overflows nor underflows.
fn window_pmf(n: u64, p: f64) -> (u64, Vec<f64>) {
    let mean = n as f64 * p;
    let half = (WINDOW_SD * (mean * (1.0 - p)).sqrt()).ceil() + 1.0;
    let first = (mean - half).floor().max(0.0) as u64;
    let last = ((mean + half).ceil() as u64).min(n);
    let mode = (((n + 1) as f64 * p).floor() as u64).clamp(first, last);
    // Ratios of successive terms: P(j + 1)/P(j) = (n − j)/(j + 1) · p/(1 − p).
    let odds = p / (1.0 - p);
    let mut ln = vec![0.0f64; (last - first + 1) as usize];
    for j in mode..last {
        let i = (j - first) as usize;
        ln[i + 1] = ln[i] + ((n - j) as f64 / (j + 1) as f64 * odds).ln();
    }
    for j in (first..mode).rev() {
        let i = (j - first) as usize;
        ln[i] = ln[i + 1] - ((n - j) as f64 / (j + 1) as f64 * odds).ln();
    }
    let w: Vec<f64> = ln.iter().map(|l| l.exp()).collect();
    let total: f64 = w.iter().sum();
    (first, w.into_iter().map(|x| x / total).collect())
}

/// Adds a Multinomial(`cells`, `pmf`) draw into `out[0..pmf.len()]`, by conditional
/// binomials: category j takes Binomial(remaining cells, pmf[j] / remaining mass).
fn multinomial(rng: &mut StdRng, cells: u64, pmf: &[f64], out: &mut [u64]) {
    let mut left = cells;
    let mut mass = 1.0;
    for (j, &q) in pmf.iter().enumerate() {
        if left == 0 {
            break;
        }
        let x = if j + 1 == pmf.len() || q >= mass {
            left
        } else {
            let share = (q / mass).clamp(0.0, 1.0);
            // A share in [0, 1] is always a valid binomial probability.
            Binomial::new(left, share).map_or(0, |b| b.sample(rng))
        };
        out[j] += x;
        left -= x;
        mass -= q;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(n: u64, pos: &[(u64, u64)], neg: &[(u64, u64)]) -> LevelCounts {
        let mut c = LevelCounts {
            members: n,
            positive: vec![0; n as usize + 1],
            negative: vec![0; n as usize + 1],
        };
        for &(k, m) in pos {
            c.positive[k as usize] += m;
        }
        for &(k, m) in neg {
            c.negative[k as usize] += m;
        }
        c
    }

    #[test]
    fn four_cells_by_hand() {
        // Positives at 1 and 0.5, negatives at 0.5 and 0: pairs 1, 1, ½, 1 of 4.
        let c = counts(2, &[(2, 1), (1, 1)], &[(1, 1), (0, 1)]);
        let pts = roc_curve(&c);
        let xy: Vec<(f64, f64)> = pts.iter().map(|p| (p.fpr, p.tpr)).collect();
        assert_eq!(xy, vec![(0.0, 0.5), (0.5, 1.0), (1.0, 1.0)]);
        assert_eq!(auroc(&pts), 0.875);
    }

    #[test]
    fn the_window_holds_the_binomial() {
        for (n, p) in [(10u64, 0.3), (1000, 0.5), (100_000, 0.001), (7, 6.0 / 7.0)] {
            let (first, pmf) = window_pmf(n, p);
            let mean: f64 = pmf
                .iter()
                .enumerate()
                .map(|(i, q)| (first + i as u64) as f64 * q)
                .sum();
            assert!(
                (mean - n as f64 * p).abs() < 1e-9 * n as f64,
                "{n} {p}: {mean}"
            );
        }
    }

    #[test]
    fn a_multinomial_group_has_the_binomial_mean_and_variance() {
        // 10 000 cells at p = 0.3 of N = 50: the redrawn counts' mean and variance.
        let c = counts(50, &[(15, 10_000)], &[(0, 1)]);
        let star = Redraw::new(&c).unwrap().replicate(&mut item_rng(3, 0, 0));
        assert_eq!(star.n_positive(), 10_000);
        let m: f64 = star
            .positive
            .iter()
            .enumerate()
            .map(|(k, x)| k as f64 * *x as f64)
            .sum::<f64>()
            / 1e4;
        let v: f64 = star
            .positive
            .iter()
            .enumerate()
            .map(|(k, x)| (k as f64 - m).powi(2) * *x as f64)
            .sum::<f64>()
            / 1e4;
        assert!((m - 15.0).abs() < 0.1, "mean {m}");
        assert!((v - 10.5).abs() < 0.6, "variance {v}");
    }
}
