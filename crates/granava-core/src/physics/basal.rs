//! What every basal friction law shares: the local state it may depend on (`BasalState`), the
//! interface the solver calls (`FrictionLaw`), with the generic backward-Euler step by a bracketed
//! root, and the gravitational acceleration. Imports nothing of the other laws: each law's file
//! (`coulomb`, `voellmy`, `granular`) implements the trait, and `friction` dispatches to them.
//!
//! Every law is written as an effective friction coefficient μ_b ≥ 0 such that the basal shear
//! stress per unit bed area is τ_b = ρ g h cosθ μ_b, opposite to the slope-parallel velocity
//! (h: slope-normal depth). The implicit friction step of the solver relies on two properties,
//! stated here because each law must keep them:
//! - μ_b is non-decreasing in the speed, so the implicit equation has one root;
//! - `mu_static` (μ_b at zero speed) is the yield coefficient: below it a flow at rest stays at
//!   rest, and the implicit step sets the momentum to zero rather than reversing it.

use wide::f64x4;

/// Gravitational acceleration (m/s²).
pub const G: f64 = 9.81;

/// Local flow state a friction law may depend on.
#[derive(Clone, Copy, Debug)]
pub struct BasalState {
    /// Slope-normal flow depth h (m).
    pub h: f64,
    /// Slope-parallel speed |u| (m/s).
    pub speed: f64,
    /// cos θ of the bed inclination.
    pub cos_theta: f64,
    /// tan θ of the bed inclination (≥ 0).
    pub tan_theta: f64,
    /// Snowball volume fraction c1 (0 for laws that ignore it).
    pub c1: f64,
    /// The granular law's ΣK at this `c1` (`GranularLaw::k_sum`, two cube roots) when the
    /// caller already has it, e.g. from the same cell's friction step; `None`: computed from
    /// `c1`. Other laws ignore it.
    pub k_sum: Option<f64>,
}

/// The basal state of four cells, one lane each: what `FrictionLaw::implicit_momentum4` reads.
/// Lane l is `BasalState` `lane(l)`.
#[derive(Clone, Copy, Debug)]
pub struct BasalLanes {
    /// Slope-normal flow depths h (m).
    pub h: f64x4,
    /// Slope-parallel speeds |u| (m/s).
    pub speed: f64x4,
    /// cos θ of the bed inclinations.
    pub cos_theta: f64x4,
    /// tan θ of the bed inclinations (≥ 0).
    pub tan_theta: f64x4,
    /// Snowball volume fractions c1 (0 where the cells carry none).
    pub c1: f64x4,
    /// The granular law's ΣK of each lane when the caller has it (`BasalState::k_sum`).
    pub k_sum: Option<f64x4>,
}

impl BasalLanes {
    /// The scalar state of lane `l`.
    pub fn lane(&self, l: usize) -> BasalState {
        BasalState {
            h: self.h.as_array()[l],
            speed: self.speed.as_array()[l],
            cos_theta: self.cos_theta.as_array()[l],
            tan_theta: self.tan_theta.as_array()[l],
            c1: self.c1.as_array()[l],
            k_sum: self.k_sum.map(|k| k.as_array()[l]),
        }
    }
}

/// A basal friction law.
pub trait FrictionLaw {
    /// Effective friction coefficient μ_b (dimensionless); non-decreasing in `s.speed`.
    fn mu(&self, s: &BasalState) -> f64;
    /// `mu` of four cells: lane l is, bit for bit, `mu(&s.lane(l))`. This default makes the four
    /// scalar calls; a law with a short closed form overrides it with the same operations.
    fn mu4(&self, s: &BasalLanes) -> f64x4 {
        f64x4::from_array(std::array::from_fn(|l| self.mu(&s.lane(l))))
    }
    /// Yield coefficient at rest: μ_b at zero speed.
    fn mu_static(&self, s: &BasalState) -> f64 {
        self.mu(&BasalState { speed: 0.0, ..*s })
    }
    /// Solves the backward-Euler friction update for the magnitude of the momentum:
    /// find m ≥ 0 with `m + a·μ_b(m·w) = m_star`, where `a` (m²/s) is the friction impulse per
    /// unit μ over the step and `w` (1/m) turns momentum into slope-parallel speed. Returns 0 when
    /// the impulse at rest already exceeds `m_star`: friction stops a flow, never reverses it.
    /// This default is a bracketed root for any monotone law; laws with a closed form override it.
    fn implicit_momentum(&self, m_star: f64, a: f64, w: f64, s: &BasalState) -> f64 {
        if m_star <= a * self.mu_static(s) {
            return 0.0;
        }
        // g(m) = m + a μ(m w) − m_star is increasing, g(0) < 0 ≤ g(m_star): bisect, then polish
        // with secant steps; 60 halvings reach round-off on any bracket.
        let g = |m: f64| m + a * self.mu(&BasalState { speed: m * w, ..*s }) - m_star;
        let (mut lo, mut hi) = (0.0, m_star);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if g(mid) > 0.0 {
                hi = mid;
            } else {
                lo = mid;
            }
            if hi - lo <= 1e-14 * m_star {
                break;
            }
        }
        0.5 * (lo + hi)
    }
    /// `implicit_momentum` of four cells at once: lane l is, bit for bit, the scalar call with
    /// lane l's arguments and state `s.lane(l)`. This default makes the four scalar calls; a law
    /// with a closed form overrides it with the same operations in the same order in every lane
    /// and its branches as selects (which copy bits), so that its square roots and divisions
    /// are four at a time.
    fn implicit_momentum4(&self, m_star: f64x4, a: f64x4, w: f64x4, s: &BasalLanes) -> f64x4 {
        each_lane(self, m_star, a, w, s)
    }
}

/// `implicit_momentum4` as four scalar calls (the trait's default, and the fallback of a law
/// whose closed form has no lane form in some of its settings).
pub fn each_lane<L: FrictionLaw + ?Sized>(
    law: &L,
    m_star: f64x4,
    a: f64x4,
    w: f64x4,
    s: &BasalLanes,
) -> f64x4 {
    let (m_star, a, w) = (m_star.as_array(), a.as_array(), w.as_array());
    f64x4::from_array(std::array::from_fn(|l| {
        law.implicit_momentum(m_star[l], a[l], w[l], &s.lane(l))
    }))
}
