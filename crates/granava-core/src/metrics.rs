//! Calibration metrics: how well a simulated outcome matches observations of an event
//! (affected-area polygons, runout along the thalweg, deposit volume). Pure functions on grids.
//!
//! Grids are the flat row-major slices of [`crate::terrain::Raster`] (row 0 at the south); every
//! slice passed together must be on the same grid. A simulated mask is typically
//! [`crate::measure::affected_mask`] (peak pressure above a threshold) and an observed mask
//! [`crate::terrain::rasterize`] of the mapped polygons.
//!
//! # Area metrics
//!
//! From the confusion counts inside an evaluation domain — TP (simulated and observed), FP
//! (simulated, not observed), FN (observed, not simulated), TN (neither) — the scores are those
//! r.avaflow reports, with the definitions of Mergili et al. (2017), *r.avaflow v1*, Geosci.
//! Model Dev. 10, 553–569, and Heidke's skill score as in Wilks, *Statistical Methods in the
//! Atmospheric Sciences*:
//!
//! | score | formula | perfect |
//! |-------|---------|---------|
//! | CSI (Jaccard) | TP / (TP + FP + FN) | 1 |
//! | TPR (hit rate, rTP) | TP / (TP + FN) | 1 |
//! | FPR (false alarm rate, rFP) | FP / (FP + TN) | 0 |
//! | HSS | 2(TP·TN − FP·FN) / ((TP+FN)(FN+TN) + (TP+FP)(FP+TN)) | 1 |
//! | D2PC | √((1 − TPR)² + FPR²) | 0 |
//! | FoC | (TP + FP) / (TP + FN) | 1 (> 1 conservative, over-predicts) |
//!
//! TN, and so FPR, HSS and D2PC, depend on how large the evaluation domain is (a wider domain
//! adds true negatives); CSI, TPR and FoC do not. Keep the domain fixed across a calibration —
//! e.g. the runout corridor or the mapped area plus a buffer.
//!
//! **Zero denominators.** Whenever a denominator above is 0 the matching error count is 0 too
//! (e.g. TP + FP + FN = 0 means FP = FN = 0), so the convention is "nothing to get wrong is
//! perfect": CSI = 1, TPR = 1, FPR = 0, HSS = 1, hence D2PC = 0. FoC is the exception: with
//! nothing observed (TP + FN = 0) it is 1 when nothing is simulated either and `None` (unbounded)
//! otherwise. No score is ever NaN.
//!
//! # Soft area metrics
//!
//! Counts of cells are piecewise constant in the model parameters: a small change of a friction
//! coefficient moves the pressure field a little but flips no cell across the threshold, so the
//! CSI does not change at all, and a derivative-free optimiser (Nelder–Mead, a pattern search)
//! sees flat plateaus, shrinks its simplex and stalls on a step. The soft variant replaces the
//! hard membership `field > thr` by a logistic one, m = σ((field − thr)/w) with
//! σ(z) = 1/(1 + e^(−z)) (or σ((ln field − ln thr)/w) on a log scale, natural for pressure, which
//! spans decades), and counts fractionally: soft TP = Σ m_sim·m_obs, FP = Σ m_sim·(1 − m_obs),
//! FN = Σ (1 − m_sim)·m_obs, TN = Σ (1 − m_sim)(1 − m_obs). The soft CSI is then a continuous,
//! differentiable function of the field, and it tends to the hard CSI as w → 0 (for fields that
//! no cell equals exactly at the threshold).
//!
//! # Runout and volume
//!
//! The runout difference is AIMEC's Δs = s_sim − s_obs along the thalweg (positive: the
//! simulation runs too far). The volume misfit is measured on a log scale, ln(V_sim / V_obs),
//! since volumes are known to a factor rather than to a number of cubic metres; for an observed
//! range [V_min, V_max] the distance is 0 inside it and the log distance to the nearer end
//! outside.

use serde::{Deserialize, Serialize};

use crate::terrain::Polyline;

pub mod roc;

/// An error of the metrics: bad observations, bad settings, mismatched grids.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricError {
    /// A volume that must be a positive number of m³ is not.
    #[error("{what} must be a positive finite volume (m³), got {value}")]
    NonPositiveVolume { what: &'static str, value: f64 },
    /// An observed volume range with min > max.
    #[error("observed volume range must have min ≤ max, got [{min_m3}, {max_m3}] m³")]
    InvalidRange { min_m3: f64, max_m3: f64 },
    /// A soft threshold with a non-finite or non-positive threshold or width.
    #[error("soft threshold: {0}")]
    InvalidSoftThreshold(String),
    /// Slices that should be on one grid have different lengths.
    #[error("grids differ: simulated {sim} cells, observed {obs}, domain {domain}")]
    LengthMismatch {
        sim: usize,
        obs: usize,
        domain: usize,
    },
    /// The objective weights a term the report does not have.
    #[error(
        "objective weights `{weight}` but the report has no {term}; set `{weight} = 0.0` to leave it out"
    )]
    MissingTerm {
        weight: &'static str,
        term: &'static str,
    },
    /// Invalid objective weights.
    #[error("objective: {0}")]
    InvalidObjective(String),
    /// A cell area that is not a positive finite number of m².
    #[error("cell area must be a positive finite number of m², got {0}")]
    InvalidCellArea(f64),
    /// A probability map counted over no members.
    #[error("a probability map needs at least one member")]
    NoMembers,
    /// A map value that is not k/N (`roc`).
    #[error(
        "cell {cell} (row-major, from the south-west) holds {value}, not a level k/{members} of a map of {members} members; is the number of members right?"
    )]
    NotALevel {
        cell: usize,
        value: f64,
        members: u64,
    },
    /// A domain without observed-affected or without observed-unaffected cells (`roc`).
    #[error(
        "the evaluation domain holds {positive} observed-affected and {negative} observed-unaffected cells; a ROC curve needs both"
    )]
    OneClass { positive: u64, negative: u64 },
    /// Too few bootstrap replicates (`roc`).
    #[error("the bootstrap needs at least 2 replicates, got {0}")]
    FewReplicates(usize),
    /// A distribution that could not be set up (`roc`).
    #[error("bootstrap draw: {0}")]
    Draw(String),
}

// ------------------------------------------------------------------------------------------
// Confusion counts and the scores built on them
// ------------------------------------------------------------------------------------------

/// Cell counts of a simulated mask against an observed one inside an evaluation domain.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Confusion {
    /// Simulated and observed.
    pub tp: u64,
    /// Simulated, not observed.
    pub fp: u64,
    /// Observed, not simulated (`fn` is a keyword; serialised as `fn`).
    #[serde(rename = "fn")]
    pub fn_: u64,
    /// Neither.
    pub tn: u64,
}

/// The confusion counts as areas (m², horizontal projection): count × cell area.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ConfusionAreas {
    pub tp_m2: f64,
    pub fp_m2: f64,
    pub fn_m2: f64,
    pub tn_m2: f64,
}

/// Counts TP, FP, FN, TN over the cells `k` with `domain[k]`: TP = #{sim ∧ obs},
/// FP = #{sim ∧ ¬obs}, FN = #{¬sim ∧ obs}, TN = #{¬sim ∧ ¬obs}.
///
/// The three slices are walked together (`zip`): a cell beyond the end of any of them counts as
/// outside the domain. Use [`check_same_len`] (or [`MetricReport::from_masks`], which does) when
/// the lengths come from user data.
pub fn confusion(sim: &[bool], obs: &[bool], domain: &[bool]) -> Confusion {
    let mut c = Confusion::default();
    for ((&s, &o), &d) in sim.iter().zip(obs).zip(domain) {
        if !d {
            continue;
        }
        match (s, o) {
            (true, true) => c.tp += 1,
            (true, false) => c.fp += 1,
            (false, true) => c.fn_ += 1,
            (false, false) => c.tn += 1,
        }
    }
    c
}

/// `Ok` when simulated, observed and domain slices have one length.
pub fn check_same_len(sim: usize, obs: usize, domain: usize) -> Result<(), MetricError> {
    if sim == obs && obs == domain {
        Ok(())
    } else {
        Err(MetricError::LengthMismatch { sim, obs, domain })
    }
}

/// The scores on real-valued counts (hard counts are a special case); see the module docs for
/// the formulas and the zero-denominator conventions.
mod score {
    /// n / d, or `if_zero` when d = 0 (then n = 0 as well for every use below).
    fn ratio(n: f64, d: f64, if_zero: f64) -> f64 {
        if d > 0.0 { n / d } else { if_zero }
    }
    pub fn csi(tp: f64, fp: f64, fn_: f64) -> f64 {
        ratio(tp, tp + fp + fn_, 1.0)
    }
    pub fn tpr(tp: f64, fn_: f64) -> f64 {
        ratio(tp, tp + fn_, 1.0)
    }
    pub fn fpr(fp: f64, tn: f64) -> f64 {
        ratio(fp, fp + tn, 0.0)
    }
    pub fn hss(tp: f64, fp: f64, fn_: f64, tn: f64) -> f64 {
        let den = (tp + fn_) * (fn_ + tn) + (tp + fp) * (fp + tn);
        ratio(2.0 * (tp * tn - fp * fn_), den, 1.0)
    }
    pub fn d2pc(tp: f64, fp: f64, fn_: f64, tn: f64) -> f64 {
        let (a, b) = (1.0 - tpr(tp, fn_), fpr(fp, tn));
        (a * a + b * b).sqrt()
    }
    pub fn foc(tp: f64, fp: f64, fn_: f64) -> Option<f64> {
        let (num, den) = (tp + fp, tp + fn_);
        if den > 0.0 {
            Some(num / den)
        } else if num > 0.0 {
            None
        } else {
            Some(1.0)
        }
    }
}

impl Confusion {
    fn f(&self) -> (f64, f64, f64, f64) {
        (
            self.tp as f64,
            self.fp as f64,
            self.fn_ as f64,
            self.tn as f64,
        )
    }
    /// Cells in the domain: TP + FP + FN + TN.
    pub fn total(&self) -> u64 {
        self.tp + self.fp + self.fn_ + self.tn
    }
    /// Simulated cells in the domain: TP + FP.
    pub fn simulated(&self) -> u64 {
        self.tp + self.fp
    }
    /// Observed cells in the domain: TP + FN.
    pub fn observed(&self) -> u64 {
        self.tp + self.fn_
    }
    /// Counts × `cell_area_m2` (see [`crate::terrain::GridGeom::cell_area`]).
    pub fn areas_m2(&self, cell_area_m2: f64) -> ConfusionAreas {
        let (tp, fp, fn_, tn) = self.f();
        ConfusionAreas {
            tp_m2: tp * cell_area_m2,
            fp_m2: fp * cell_area_m2,
            fn_m2: fn_ * cell_area_m2,
            tn_m2: tn * cell_area_m2,
        }
    }
    /// Critical success index (Jaccard index) CSI = TP / (TP + FP + FN) ∈ [0, 1]; 1 when
    /// TP + FP + FN = 0 (nothing simulated, nothing observed).
    pub fn csi(&self) -> f64 {
        let (tp, fp, fn_, _) = self.f();
        score::csi(tp, fp, fn_)
    }
    /// True-positive rate (hit rate) TPR = TP / (TP + FN) ∈ [0, 1]; 1 when nothing is observed.
    pub fn tpr(&self) -> f64 {
        let (tp, _, fn_, _) = self.f();
        score::tpr(tp, fn_)
    }
    /// False-positive rate FPR = FP / (FP + TN) ∈ [0, 1]; 0 when every domain cell is observed.
    pub fn fpr(&self) -> f64 {
        let (_, fp, _, tn) = self.f();
        score::fpr(fp, tn)
    }
    /// Heidke skill score HSS = 2(TP·TN − FP·FN) / ((TP+FN)(FN+TN) + (TP+FP)(FP+TN)) ∈ [−1, 1]
    /// (0: no better than chance); 1 when the denominator is 0, which happens only when
    /// FP = FN = 0 (simulated and observed masks agree, each empty or full).
    pub fn hss(&self) -> f64 {
        let (tp, fp, fn_, tn) = self.f();
        score::hss(tp, fp, fn_, tn)
    }
    /// Distance to perfect classification D2PC = √((1 − TPR)² + FPR²) ∈ [0, √2], with TPR and
    /// FPR under their conventions above (so never NaN; 0 is perfect).
    pub fn d2pc(&self) -> f64 {
        let (tp, fp, fn_, tn) = self.f();
        score::d2pc(tp, fp, fn_, tn)
    }
    /// Factor of conservativeness FoC = (TP + FP) / (TP + FN): simulated over observed area
    /// (> 1 over-predicts). With nothing observed: `Some(1.0)` if nothing is simulated either,
    /// `None` (unbounded) otherwise.
    pub fn foc(&self) -> Option<f64> {
        let (tp, fp, fn_, _) = self.f();
        score::foc(tp, fp, fn_)
    }
}

// ------------------------------------------------------------------------------------------
// Soft (logistic) membership
// ------------------------------------------------------------------------------------------

/// On which scale a soft threshold compares a field.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SoftScale {
    /// m = σ((v − thr)/w); `w` in the units of the field.
    #[default]
    Linear,
    /// m = σ((ln v − ln thr)/w) for v > 0, m = 0 for v ≤ 0; `w` dimensionless (w = 0.1: the
    /// membership goes from 0.27 to 0.73 between thr·e^(−0.1) and thr·e^(0.1), about ±10 %).
    /// Natural for pressure, which spans decades.
    Log,
}

/// A logistic replacement of the hard test `v > threshold`, of width `width`; width 0 is the
/// hard test itself.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SoftThreshold {
    /// Threshold, in the units of the field (kPa for a pressure field, m for depth).
    pub threshold: f64,
    /// Width w ≥ 0 of the transition: in field units on the linear scale, in units of ln on
    /// the log scale.
    pub width: f64,
    /// Linear or log comparison. Default linear.
    #[serde(default)]
    pub scale: SoftScale,
}

/// The logistic function σ(z) = 1/(1 + e^(−z)), evaluated without overflow; σ(±∞) = 1, 0 and
/// σ(NaN) = 0.
pub fn logistic(z: f64) -> f64 {
    if z.is_nan() {
        0.0
    } else if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

impl SoftThreshold {
    /// Linear scale: m = σ((v − threshold)/width). `threshold` finite, `width` finite ≥ 0.
    pub fn linear(threshold: f64, width: f64) -> Result<Self, MetricError> {
        let s = Self {
            threshold,
            width,
            scale: SoftScale::Linear,
        };
        s.validate().map(|_| s)
    }
    /// Log scale: m = σ((ln v − ln threshold)/width). `threshold` > 0, `width` finite ≥ 0.
    pub fn log(threshold: f64, width: f64) -> Result<Self, MetricError> {
        let s = Self {
            threshold,
            width,
            scale: SoftScale::Log,
        };
        s.validate().map(|_| s)
    }
    /// Checks the settings (for values read from a file).
    pub fn validate(&self) -> Result<(), MetricError> {
        if !self.threshold.is_finite() {
            return Err(MetricError::InvalidSoftThreshold(format!(
                "threshold must be finite, got {}",
                self.threshold
            )));
        }
        if self.scale == SoftScale::Log && !(self.threshold > 0.0) {
            return Err(MetricError::InvalidSoftThreshold(format!(
                "a log-scale threshold must be > 0, got {}",
                self.threshold
            )));
        }
        if !(self.width >= 0.0 && self.width.is_finite()) {
            return Err(MetricError::InvalidSoftThreshold(format!(
                "width must be a finite number ≥ 0, got {}",
                self.width
            )));
        }
        Ok(())
    }
    /// The hard test `v > threshold` (false for NaN, which is NODATA).
    pub fn hard(&self, v: f64) -> bool {
        v > self.threshold
    }
    /// Membership m(v) ∈ [0, 1]: σ((v − thr)/w) or σ((ln v − ln thr)/w); with w = 0 the hard
    /// test as 0 or 1. NaN (NODATA) has membership 0, and so has v ≤ 0 on the log scale.
    pub fn membership(&self, v: f64) -> f64 {
        if v.is_nan() {
            return 0.0;
        }
        if self.width == 0.0 {
            return if self.hard(v) { 1.0 } else { 0.0 };
        }
        match self.scale {
            SoftScale::Linear => logistic((v - self.threshold) / self.width),
            SoftScale::Log => {
                if v > 0.0 {
                    logistic((v.ln() - self.threshold.ln()) / self.width)
                } else {
                    0.0
                }
            }
        }
    }
    /// Memberships of every cell of a field.
    pub fn memberships(&self, field: &[f64]) -> Vec<f64> {
        field.iter().map(|&v| self.membership(v)).collect()
    }
    /// The hard mask `field > threshold` of every cell.
    pub fn hard_mask(&self, field: &[f64]) -> Vec<bool> {
        field.iter().map(|&v| self.hard(v)).collect()
    }
}

/// Fractional confusion counts from memberships (see [`soft_confusion`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SoftConfusion {
    pub tp: f64,
    pub fp: f64,
    #[serde(rename = "fn")]
    pub fn_: f64,
    pub tn: f64,
}

/// Soft counts over the cells with `domain[k]`, with m = `sim_membership[k]` clamped to [0, 1]
/// (NaN as 0) and o = 1 where `obs[k]`, 0 elsewhere: TP = Σ m·o, FP = Σ m·(1 − o),
/// FN = Σ (1 − m)·o, TN = Σ (1 − m)(1 − o). With memberships that are all 0 or 1 these are the
/// hard counts of [`confusion`]. Slices are walked together as in [`confusion`].
pub fn soft_confusion(sim_membership: &[f64], obs: &[bool], domain: &[bool]) -> SoftConfusion {
    let mut c = SoftConfusion::default();
    for ((&m, &o), &d) in sim_membership.iter().zip(obs).zip(domain) {
        if !d {
            continue;
        }
        let m = if m.is_nan() { 0.0 } else { m.clamp(0.0, 1.0) };
        if o {
            c.tp += m;
            c.fn_ += 1.0 - m;
        } else {
            c.fp += m;
            c.tn += 1.0 - m;
        }
    }
    c
}

impl SoftConfusion {
    /// Soft CSI = TP / (TP + FP + FN) on soft counts; 1 when the denominator is 0. Continuous in
    /// the memberships wherever TP + FP + FN > 0 (always, when anything is observed).
    pub fn csi(&self) -> f64 {
        score::csi(self.tp, self.fp, self.fn_)
    }
    /// Soft TPR = TP / (TP + FN); 1 when the denominator is 0.
    pub fn tpr(&self) -> f64 {
        score::tpr(self.tp, self.fn_)
    }
    /// Soft FPR = FP / (FP + TN); 0 when the denominator is 0.
    pub fn fpr(&self) -> f64 {
        score::fpr(self.fp, self.tn)
    }
    /// Soft HSS, formula as [`Confusion::hss`]; 1 when the denominator is 0.
    pub fn hss(&self) -> f64 {
        score::hss(self.tp, self.fp, self.fn_, self.tn)
    }
    /// Soft D2PC = √((1 − TPR)² + FPR²).
    pub fn d2pc(&self) -> f64 {
        score::d2pc(self.tp, self.fp, self.fn_, self.tn)
    }
    /// Soft FoC = (TP + FP) / (TP + FN); conventions as [`Confusion::foc`].
    pub fn foc(&self) -> Option<f64> {
        score::foc(self.tp, self.fp, self.fn_)
    }
}

/// Soft CSI of a field against an observed mask: [`soft_confusion`] of
/// `soft.memberships(field)`, then [`SoftConfusion::csi`].
pub fn soft_csi(field: &[f64], soft: &SoftThreshold, obs: &[bool], domain: &[bool]) -> f64 {
    soft_confusion(&soft.memberships(field), obs, domain).csi()
}

// ------------------------------------------------------------------------------------------
// Runout
// ------------------------------------------------------------------------------------------

/// Runout difference along the thalweg, AvaFrame AIMEC style: Δs = s_sim − s_obs (m,
/// horizontal distance along the thalweg). Positive: the simulation runs too far; negative:
/// it stops short. Non-finite input gives a non-finite result.
pub fn runout_difference(sim_runout_m: f64, obs_runout_m: f64) -> f64 {
    sim_runout_m - obs_runout_m
}

/// A point projected onto the thalweg.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ThalwegPoint {
    /// Distance along the thalweg from its start to the foot of the perpendicular (m).
    pub s_m: f64,
    /// Distance of the point from the thalweg (m, ≥ 0).
    pub offset_m: f64,
}

/// Projects an observed runout point (map coordinates, m) onto the thalweg with
/// [`Polyline::project`]: s = distance along the thalweg to the nearest point of it, offset =
/// distance to that point. `None` for a thalweg of fewer than two points or a non-finite point.
/// A large offset means the point is not on this path; judge it against the corridor width.
pub fn project_runout_point(thalweg: &Polyline, x_m: f64, y_m: f64) -> Option<ThalwegPoint> {
    if thalweg.points.len() < 2 || !x_m.is_finite() || !y_m.is_finite() {
        return None;
    }
    let (s_m, offset_m) = thalweg.project(x_m, y_m);
    (s_m.is_finite() && offset_m.is_finite()).then_some(ThalwegPoint { s_m, offset_m })
}

/// Runout of a mask along the thalweg: `max { s[k] : mask[k], s[k] finite }` with `thalweg_s` as
/// in [`crate::scene::Scene::thalweg_s`] (NaN outside the corridor). `None` when no masked cell
/// lies in the corridor. The grid form of [`crate::measure::runout_m`].
pub fn runout_along_thalweg_m(thalweg_s: &[f64], mask: &[bool]) -> Option<f64> {
    thalweg_s
        .iter()
        .zip(mask)
        .filter(|(s, m)| **m && s.is_finite())
        .map(|(s, _)| *s)
        .reduce(f64::max)
}

// ------------------------------------------------------------------------------------------
// Volume
// ------------------------------------------------------------------------------------------

fn positive_volume(what: &'static str, value: f64) -> Result<f64, MetricError> {
    if value > 0.0 && value.is_finite() {
        Ok(value)
    } else {
        Err(MetricError::NonPositiveVolume { what, value })
    }
}

/// Deposit-volume log ratio ln(V_sim / V_obs): 0 for a match, ln 2 ≈ 0.69 for twice the
/// observed volume, −ln 2 for half. Both volumes must be positive and finite (a simulation
/// that deposits nothing has no log ratio: an error, not −∞).
///
/// The simulated deposit volume is the caller's choice, e.g. `budget.deposited_m3` (plus
/// `budget.flowing_m3` when material is still at rest in the flow) of a run that has stopped.
pub fn volume_log_ratio(sim_volume_m3: f64, obs_volume_m3: f64) -> Result<f64, MetricError> {
    let s = positive_volume("simulated volume", sim_volume_m3)?;
    let o = positive_volume("observed volume", obs_volume_m3)?;
    Ok((s / o).ln())
}

/// An observed volume given as a range, e.g. (1–3)·10⁵ m³; a point observation has
/// min = max.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeRange {
    pub min_m3: f64,
    pub max_m3: f64,
}

impl VolumeRange {
    /// A range with 0 < min ≤ max, both finite.
    pub fn new(min_m3: f64, max_m3: f64) -> Result<Self, MetricError> {
        let r = Self { min_m3, max_m3 };
        r.validate().map(|_| r)
    }
    /// A single observed volume.
    pub fn point(v_m3: f64) -> Result<Self, MetricError> {
        Self::new(v_m3, v_m3)
    }
    /// Checks 0 < min ≤ max < ∞ (for values read from a file).
    pub fn validate(&self) -> Result<(), MetricError> {
        positive_volume("observed minimum volume", self.min_m3)?;
        positive_volume("observed maximum volume", self.max_m3)?;
        if self.min_m3 > self.max_m3 {
            return Err(MetricError::InvalidRange {
                min_m3: self.min_m3,
                max_m3: self.max_m3,
            });
        }
        Ok(())
    }
}

/// Log distance of a simulated volume to an observed range:
/// d = ln(V_min / V) for V < V_min, 0 for V_min ≤ V ≤ V_max, ln(V / V_max) for V > V_max.
/// Always ≥ 0; for a point range it is |ln(V / V_obs)|. Errors as [`volume_log_ratio`] and
/// [`VolumeRange::validate`].
pub fn volume_log_distance(sim_volume_m3: f64, obs: &VolumeRange) -> Result<f64, MetricError> {
    obs.validate()?;
    let v = positive_volume("simulated volume", sim_volume_m3)?;
    Ok(if v < obs.min_m3 {
        (obs.min_m3 / v).ln()
    } else if v > obs.max_m3 {
        (v / obs.max_m3).ln()
    } else {
        0.0
    })
}

// ------------------------------------------------------------------------------------------
// Report and objective
// ------------------------------------------------------------------------------------------

/// Every metric of one simulation against one observation, as one flat row for CSV or JSON.
/// Fields the observation does not provide are `None` (an empty CSV cell, JSON `null`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MetricReport {
    /// A name for the row (parameter set, run id); empty by default.
    pub label: String,
    pub tp_cells: u64,
    pub fp_cells: u64,
    pub fn_cells: u64,
    pub tn_cells: u64,
    /// Simulated area in the domain (m²): (TP + FP) × cell area.
    pub sim_area_m2: f64,
    /// Observed area in the domain (m²): (TP + FN) × cell area.
    pub obs_area_m2: f64,
    /// Overlap (m²): TP × cell area.
    pub tp_area_m2: f64,
    pub csi: f64,
    pub tpr: f64,
    pub fpr: f64,
    pub hss: f64,
    pub d2pc: f64,
    /// `None` when nothing is observed but something is simulated.
    pub foc: Option<f64>,
    /// Soft CSI, when set with [`MetricReport::with_soft`].
    pub soft_csi: Option<f64>,
    pub sim_runout_m: Option<f64>,
    pub obs_runout_m: Option<f64>,
    /// s_sim − s_obs (m), when both runouts are known.
    pub runout_difference_m: Option<f64>,
    pub sim_volume_m3: Option<f64>,
    pub obs_volume_min_m3: Option<f64>,
    pub obs_volume_max_m3: Option<f64>,
    /// ln(V_sim / V_obs) against the geometric mean √(V_min·V_max) of the range.
    pub volume_log_ratio: Option<f64>,
    /// Log distance to the observed range (0 inside it).
    pub volume_log_distance: Option<f64>,
    /// Value of the objective, when set with [`MetricReport::with_objective`].
    pub objective: Option<f64>,
}

impl MetricReport {
    /// Area metrics from counts; `cell_area_m2` converts counts to areas.
    pub fn from_confusion(c: &Confusion, cell_area_m2: f64) -> Self {
        let a = c.areas_m2(cell_area_m2);
        Self {
            tp_cells: c.tp,
            fp_cells: c.fp,
            fn_cells: c.fn_,
            tn_cells: c.tn,
            sim_area_m2: a.tp_m2 + a.fp_m2,
            obs_area_m2: a.tp_m2 + a.fn_m2,
            tp_area_m2: a.tp_m2,
            csi: c.csi(),
            tpr: c.tpr(),
            fpr: c.fpr(),
            hss: c.hss(),
            d2pc: c.d2pc(),
            foc: c.foc(),
            ..Self::default()
        }
    }
    /// Area metrics from masks, checking that the three are on one grid and that the cell area
    /// is a positive finite number.
    pub fn from_masks(
        sim: &[bool],
        obs: &[bool],
        domain: &[bool],
        cell_area_m2: f64,
    ) -> Result<Self, MetricError> {
        check_same_len(sim.len(), obs.len(), domain.len())?;
        if !(cell_area_m2 > 0.0 && cell_area_m2.is_finite()) {
            return Err(MetricError::InvalidCellArea(cell_area_m2));
        }
        Ok(Self::from_confusion(
            &confusion(sim, obs, domain),
            cell_area_m2,
        ))
    }
    /// Names the row.
    pub fn with_label(mut self, label: impl Into<String>) -> Self {
        self.label = label.into();
        self
    }
    /// Adds the soft CSI of soft counts.
    pub fn with_soft(mut self, soft: &SoftConfusion) -> Self {
        self.soft_csi = Some(soft.csi());
        self
    }
    /// Adds runouts (m along the thalweg). A `None` or non-finite simulated runout (the flow
    /// reached no corridor cell) leaves the difference `None`.
    pub fn with_runout(mut self, sim_runout_m: Option<f64>, obs_runout_m: f64) -> Self {
        let sim = sim_runout_m.filter(|v| v.is_finite());
        let obs = Some(obs_runout_m).filter(|v| v.is_finite());
        self.sim_runout_m = sim;
        self.obs_runout_m = obs;
        self.runout_difference_m = sim.zip(obs).map(|(s, o)| runout_difference(s, o));
        self
    }
    /// Adds the volume misfit of a simulated deposit volume against an observed range.
    /// The observed range must be valid; a simulated volume ≤ 0 (nothing deposited) is
    /// recorded but leaves the log ratio and distance `None`.
    pub fn with_volume(
        mut self,
        sim_volume_m3: f64,
        obs: &VolumeRange,
    ) -> Result<Self, MetricError> {
        obs.validate()?;
        self.sim_volume_m3 = Some(sim_volume_m3).filter(|v| v.is_finite());
        self.obs_volume_min_m3 = Some(obs.min_m3);
        self.obs_volume_max_m3 = Some(obs.max_m3);
        let centre = (obs.min_m3 * obs.max_m3).sqrt();
        self.volume_log_ratio = volume_log_ratio(sim_volume_m3, centre).ok();
        self.volume_log_distance = volume_log_distance(sim_volume_m3, obs).ok();
        Ok(self)
    }
    /// Evaluates `obj` on this report and stores the value.
    pub fn with_objective(mut self, obj: &Objective) -> Result<Self, MetricError> {
        self.objective = Some(obj.value(&self)?);
        Ok(self)
    }
}

/// Weights of a scalar objective to minimise in a calibration:
///
/// J = area·(1 − CSI*) + runout·|Δs| / runout_scale_m + volume·d_V + d2pc·D2PC,
///
/// where CSI* is the soft CSI when `soft_area` is set and the hard CSI otherwise, Δs the runout
/// difference (m) and d_V the volume log distance to the observed range. J = 0 is a perfect
/// match; each term is dimensionless (runout in units of `runout_scale_m`; d_V = ln 2 ≈ 0.69 at
/// a factor of 2 outside the range). A term with weight 0 is left out and need not be in the
/// report; a weighted term the report lacks is an error ([`MetricError::MissingTerm`]), so an
/// unobserved quantity must be given weight 0 explicitly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Objective {
    /// Weight of 1 − CSI. Default 1.
    pub area: f64,
    /// Use the soft CSI for the area term (needs [`MetricReport::with_soft`]). Default true.
    pub soft_area: bool,
    /// Weight of |Δs| / `runout_scale_m`. Default 1.
    pub runout: f64,
    /// Runout difference that counts as much as CSI 0 against 1 (m). Default 100.
    pub runout_scale_m: f64,
    /// Weight of the volume log distance. Default 1.
    pub volume: f64,
    /// Weight of D2PC. Default 0 (it overlaps with the CSI and depends on the domain size).
    pub d2pc: f64,
}

impl Default for Objective {
    fn default() -> Self {
        Self {
            area: 1.0,
            soft_area: true,
            runout: 1.0,
            runout_scale_m: 100.0,
            volume: 1.0,
            d2pc: 0.0,
        }
    }
}

impl Objective {
    /// Checks that the weights are finite and ≥ 0 and the runout scale is positive.
    pub fn validate(&self) -> Result<(), MetricError> {
        for (k, w) in [
            ("area", self.area),
            ("runout", self.runout),
            ("volume", self.volume),
            ("d2pc", self.d2pc),
        ] {
            if !(w >= 0.0 && w.is_finite()) {
                return Err(MetricError::InvalidObjective(format!(
                    "weight `{k}` must be a finite number ≥ 0, got {w}"
                )));
            }
        }
        if !(self.runout_scale_m > 0.0 && self.runout_scale_m.is_finite()) {
            return Err(MetricError::InvalidObjective(format!(
                "`runout_scale_m` must be a positive number of metres, got {}",
                self.runout_scale_m
            )));
        }
        Ok(())
    }
    /// J of a report (formula in the type's docs).
    pub fn value(&self, r: &MetricReport) -> Result<f64, MetricError> {
        self.validate()?;
        let mut j = 0.0;
        if self.area > 0.0 {
            let csi = if self.soft_area {
                r.soft_csi.ok_or(MetricError::MissingTerm {
                    weight: "area",
                    term: "soft CSI (add it with with_soft, or set soft_area = false)",
                })?
            } else {
                r.csi
            };
            j += self.area * (1.0 - csi);
        }
        if self.runout > 0.0 {
            let ds = r.runout_difference_m.ok_or(MetricError::MissingTerm {
                weight: "runout",
                term: "runout difference (no observed runout, or no simulated cell in the corridor)",
            })?;
            j += self.runout * ds.abs() / self.runout_scale_m;
        }
        if self.volume > 0.0 {
            let d = r.volume_log_distance.ok_or(MetricError::MissingTerm {
                weight: "volume",
                term: "volume log distance (no observed volume, or no simulated deposit)",
            })?;
            j += self.volume * d;
        }
        if self.d2pc > 0.0 {
            j += self.d2pc * r.d2pc;
        }
        Ok(j)
    }
}
