//! The granular snow model of the seed paper (J. Hydrosci. Hydraul. Eng. 17(1), 1999), in the
//! implementable reading of docs/MODEL.md: basal resistance (Eqs. 1–14), snowball flocculation
//! (Eqs. 15–19). Erosion and deposition rates (Eqs. 20–21) are in `processes`.
//!
//! Two solid phases: snow particles (d_ps, volume fraction c̃_s) and snowballs (d_p1, c1), with
//! c̃_s + c1 = c̃_s0 (Eq. 7). Densities enter only as ratios: ρ_ps = ρ_p1, ρ_m = c̃_s0 ρ_p1.

use serde::{Deserialize, Serialize};

use super::basal::{BasalLanes, BasalState, FrictionLaw, G, each_lane};
use super::param::ParamError;
use super::select::{max, max4, min4};
use wide::f64x4;

/// 4√15 / (75√π): the collisional prefactor of K1 and K2 (dense-limit kinetic theory), to the
/// last bit (test `a_coll_is_its_formula`; `f64::sqrt` is not usable in a const).
const A_COLL: f64 = 0.116_538_499_263_155_11;

/// How the basal resistance is evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ResistanceForm {
    /// docs/MODEL.md §3: Johnson–Jackson wall law plus the shear layer as an effective friction
    /// μ_b(U, h, c1), defined on any slope; equal to Eq. 10 at uniform equilibrium.
    #[default]
    Regularised,
    /// Eqs. 9–14 as printed, τ_b = ρ_m f U² with f = (0.4√K + U_s1)⁻² fixed by the local slope,
    /// depth and c1; shear (K > 0) where tanθ > α tanφ_s. Where the printed slip law fails
    /// (U_s1 → 0 as tanθ → α tanδ, negative below) it hands over linearly in tanθ to the plug
    /// law a + BX between tanθ = α tanδ and the slope where U_s1 = `us1_floor`
    /// (`GranularLaw::paper`). `paper_literal` is the former name.
    #[serde(alias = "paper_literal")]
    Paper,
}

/// The solid volume V in the flocculation rate (Eq. 17), docs/MODEL.md §4.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum FlocculationVolume {
    /// V = c̄_m = c̃_s0: every solid counts as a collision partner, n∞ decays exponentially and
    /// c1 reaches the cap c̃_s0 in finite time (no limit but the cap).
    BulkFraction,
    /// V = π d_ps³ n∞ / 6 ≈ c̃_s, Eq. 17 as printed with the colliding particles the free snow
    /// particles of Eq. 19's two sizes (d_m = d_ps): the rate falls as flocculation uses them
    /// up, ν/(1 + kν), so c1 → c̃_s0 only as 1/t. The paper's own limit; the default.
    #[default]
    ParticleVolume,
}

/// Parameters of the granular law, defaults from docs/MODEL.md §6 (the dry Gongen-dake case).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GranularParams {
    /// Specularity coefficient φ′ (dimensionless, > 0). Default 0.04 (dry case).
    pub phi_prime: f64,
    /// Bed friction angle δ (degrees). Default 2.
    pub delta_deg: f64,
    /// Bulk solids fraction c̃_s0. Default 0.56.
    pub cs0: f64,
    /// Snow-particle diameter d_ps (m). Default 0.002.
    pub d_ps_m: f64,
    /// Snowball diameter d_p1 (m). Default 0.1.
    pub d_p1_m: f64,
    /// Restitution coefficient of snow particles e_s. Default 0.4.
    pub e_s: f64,
    /// Restitution coefficient of snowballs e1. Default 0.4.
    pub e_1: f64,
    /// Exponent m of Eq. 8. Default 0.2.
    pub m_exponent: f64,
    /// Maximum packing c* (assumed, random close packing). Default 0.65.
    pub c_star: f64,
    /// Minimum fraction for a static skeleton c_smin (assumed, < c̃_s0). Default 0.50.
    pub cs_min: f64,
    /// Slope angle (degrees) below which the flow is a plug (K = 0); sets tan φ_s = tan θ_K0 / α
    /// (assumed from the paper's "K = 0 below about 38°"). Default 38.
    pub plug_below_deg: f64,
    /// Which resistance form. Default regularised.
    pub form: ResistanceForm,
    /// Paper form: the printed slip velocity U_s1 (dimensionless) below which the law hands over
    /// to the plug law (gentle slopes; dry 1.7°–2.2°, wet 4.2°–6.7° at the default). Default 0.5.
    pub us1_floor: f64,
    /// Paper form only, an extension that is not the paper's (docs/MODEL.md §3, "The paper form
    /// with a yield"): keep the plug law's Coulomb part α tanδ at every slope, μ_b = α tanδ +
    /// Eq. 9–10's drag, so that the flow can stop wherever tanθ < α tanδ instead of only where
    /// its speed falls below U_min. Default false (the paper as printed).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub paper_yield: bool,
}

impl Default for GranularParams {
    fn default() -> Self {
        Self {
            phi_prime: 0.04,
            delta_deg: 2.0,
            cs0: 0.56,
            d_ps_m: 0.002,
            d_p1_m: 0.1,
            e_s: 0.4,
            e_1: 0.4,
            m_exponent: 0.2,
            c_star: 0.65,
            cs_min: 0.50,
            plug_below_deg: 38.0,
            form: ResistanceForm::Regularised,
            us1_floor: 0.5,
            paper_yield: false,
        }
    }
}

/// The granular law with its state-independent constants computed once (serde goes through
/// `GranularParams`, so a scene names only the parameters).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "GranularParams", into = "GranularParams")]
pub struct Granular {
    pub params: GranularParams,
    pub law: GranularLaw,
}

impl From<GranularParams> for Granular {
    fn from(params: GranularParams) -> Self {
        let law = params.law();
        Self { params, law }
    }
}

impl From<Granular> for GranularParams {
    fn from(g: Granular) -> Self {
        g.params
    }
}

/// Radial distribution function g0(c) = [1 − (c/c*)^{1/3}]⁻¹ (Eq. 6), c capped below c*.
#[inline]
pub fn g0(c: f64, c_star: f64) -> f64 {
    let c = c.clamp(0.0, 0.999 * c_star);
    1.0 / (1.0 - (c / c_star).cbrt())
}

/// Constants of the law that do not depend on the local state, computed once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GranularLaw {
    pub p_phi_prime: f64,
    /// α (Eq. 8).
    pub alpha: f64,
    /// Coulomb part a = α tan δ.
    pub a: f64,
    /// Onset of internal shear b = α tan φ_s.
    pub b: f64,
    /// Slip coefficient B of the wall law.
    pub big_b: f64,
    cs0: f64,
    d_ratio: f64,
    d_p1: f64,
    e_s: f64,
    e_1: f64,
    c_star: f64,
    tan_delta: f64,
    tan_phi_s: f64,
    pub form: ResistanceForm,
    us1_floor: f64,
    /// Paper form: tanθ at which the printed U_s1 equals `us1_floor`; from here up the law is
    /// Eq. 10 as printed, below it hands over to the plug law (reaching it at tanθ = a).
    pub tan_handover: f64,
    /// The Coulomb part the paper form keeps where Eq. 10 takes over (weight w): α tanδ with
    /// `paper_yield`, else 0 (Eq. 10 as printed has no yield).
    yield_a: f64,
    /// √(c̃_s0/ΣK) and ΣK at c1 = 0 (fresh snow, no snowballs), cached: `k_sum` costs two
    /// cube roots and the friction step asks for it in every sheared cell.
    sqrt_cs0_ksum0: f64,
    k_sum0: f64,
}

impl GranularParams {
    /// Checks physical ranges, naming the key (under `friction.`).
    pub fn validate(&self) -> Result<(), ParamError> {
        let p = self;
        let bad =
            |k: &str, why: &str, v: f64| Err(ParamError(format!("friction.{k} {why}, got {v}")));
        if !(p.phi_prime > 0.0 && p.phi_prime <= 1.0) {
            return bad(
                "phi_prime",
                "(specularity coefficient) must be in (0, 1]",
                p.phi_prime,
            );
        }
        if !(p.delta_deg >= 0.0 && p.delta_deg < 60.0) {
            return bad(
                "delta_deg",
                "(bed friction angle) must be in [0, 60) degrees",
                p.delta_deg,
            );
        }
        if !(p.c_star > 0.0 && p.c_star < 0.75) {
            return bad("c_star", "must be in (0, 0.75)", p.c_star);
        }
        if !(p.cs0 > 0.0 && p.cs0 < p.c_star) {
            return bad("cs0", "must be in (0, c_star)", p.cs0);
        }
        if !(p.cs_min >= 0.0 && p.cs_min < p.cs0) {
            return bad("cs_min", "must be in [0, cs0)", p.cs_min);
        }
        if !(p.d_ps_m > 0.0 && p.d_p1_m > p.d_ps_m && p.d_p1_m < 10.0) {
            return bad(
                "d_p1_m",
                "must exceed d_ps_m > 0 (snowballs are larger than particles)",
                p.d_p1_m,
            );
        }
        for (k, e) in [("e_s", p.e_s), ("e_1", p.e_1)] {
            if !(0.0..1.0).contains(&e) {
                return bad(k, "(restitution) must be in [0, 1)", e);
            }
        }
        if !(p.m_exponent > 0.0 && p.m_exponent.is_finite()) {
            return bad("m_exponent", "must be positive", p.m_exponent);
        }
        if !(p.plug_below_deg > 0.0 && p.plug_below_deg < 89.0) {
            return bad(
                "plug_below_deg",
                "must be in (0, 89) degrees",
                p.plug_below_deg,
            );
        }
        if !(p.us1_floor > 0.0) {
            return bad("us1_floor", "must be positive", p.us1_floor);
        }
        let l = self.law();
        if !(l.alpha > 0.0 && l.alpha < 1.0) {
            return Err(ParamError(format!(
                "friction: α = ((cs0 − cs_min)/(c_star − cs_min))^m = {} must lie in (0, 1); adjust cs0, cs_min or c_star",
                l.alpha
            )));
        }
        if l.b <= l.a {
            return Err(ParamError(
                "friction: the plug limit tan(plug_below_deg) must exceed α tan(delta_deg)".into(),
            ));
        }
        if p.paper_yield && l.form != ResistanceForm::Paper {
            return Err(ParamError(
                "friction.paper_yield applies to form = \"paper\" only (the regularised form has \
                 the yield α tanδ already); remove it or set friction.form = \"paper\""
                    .into(),
            ));
        }
        if l.form == ResistanceForm::Paper && l.tan_handover >= l.b {
            return Err(ParamError(format!(
                "friction.us1_floor = {} puts the paper form's hand-over to the plug law at {:.1}°, \
                 above the onset of shear at plug_below_deg; lower it (default 0.5)",
                p.us1_floor,
                l.tan_handover.atan().to_degrees()
            )));
        }
        Ok(())
    }

    pub fn law(&self) -> GranularLaw {
        let p = self;
        let x = ((p.cs0 - p.cs_min) / (p.c_star - p.cs_min)).clamp(0.0, 1.0);
        let alpha = x.powf(p.m_exponent);
        let tan_delta = p.delta_deg.to_radians().tan();
        let tan_phi_s = p.plug_below_deg.to_radians().tan() / alpha.max(1e-12);
        let g0s = g0(p.cs0, p.c_star);
        let big_b = std::f64::consts::PI * 3f64.sqrt() * p.phi_prime / (6.0 * p.c_star)
            * ((1.0 - alpha) * g0s / (2.0 * (1.0 + p.e_s) * p.cs0)).sqrt();
        GranularLaw {
            p_phi_prime: p.phi_prime,
            alpha,
            a: alpha * tan_delta,
            b: alpha * tan_phi_s,
            big_b,
            cs0: p.cs0,
            d_ratio: p.d_ps_m / p.d_p1_m,
            d_p1: p.d_p1_m,
            e_s: p.e_s,
            e_1: p.e_1,
            c_star: p.c_star,
            tan_delta,
            tan_phi_s,
            form: p.form,
            us1_floor: p.us1_floor,
            tan_handover: 0.0,
            yield_a: if p.paper_yield {
                alpha * tan_delta
            } else {
                0.0
            },
            sqrt_cs0_ksum0: 0.0,
            k_sum0: 0.0,
        }
        .with_cache()
    }
}

impl GranularLaw {
    /// Fills the cached constants from the others.
    fn with_cache(mut self) -> Self {
        self.k_sum0 = self.k_sum(0.0);
        self.sqrt_cs0_ksum0 = (self.cs0 / self.k_sum0).sqrt();
        // U_s1 = (t − a)/(B√t) = F is a quadratic in √t with one positive root.
        let fb = self.us1_floor * self.big_b;
        self.tan_handover = (0.5 * (fb + (fb * fb + 4.0 * self.a).sqrt())).powi(2);
        self
    }

    /// Whether ΣK can reach μ_b, the backward-Euler step or the shear rate at state `s` (its
    /// `k_sum` aside): the regularised form reads it (through A′) only past the plug limit
    /// X > (b − a)/B, the paper form (through K) only where Eq. 11's K > 0, tanθ > α tanφ_s.
    /// Elsewhere any positive ΣK gives the same bits, so the solver skips its two cube roots
    /// there (`snow::k_sum_for`): most cells of a flow are plugs or on slopes below 38°. The
    /// regularised test keeps a 1e-9 margin because the implicit step decides on its plug
    /// root, which is m* at most up to rounding, not on the state's speed.
    #[inline]
    pub fn reads_k_sum(&self, s: &BasalState) -> bool {
        match self.form {
            ResistanceForm::Regularised => {
                let vg = (G * max(s.h, 1e-9) * s.cos_theta).sqrt();
                s.speed.abs() / vg > (self.b - self.a) / self.big_b * (1.0 - 1e-9)
            }
            ResistanceForm::Paper => {
                1.0 - self.alpha * self.tan_phi_s / max(s.tan_theta, 1e-12) > 0.0
            }
        }
    }

    /// √(c̃_s0/ΣK(c1)) of state `s`: the same value as computing it, from the cache when
    /// c1 ≤ 0 (`k_sum` clamps c1 to [0, c̃_s0], so any c1 ≤ 0 is c1 = 0).
    #[inline]
    pub(crate) fn sqrt_cs0_over_ksum(&self, s: &BasalState) -> f64 {
        if s.c1 <= 0.0 {
            self.sqrt_cs0_ksum0
        } else {
            (self.cs0 / self.k_sum_of(s)).sqrt()
        }
    }

    /// `k_sum(c1)`, from the cache at c1 ≤ 0 (fresh snow: `k_sum` clamps c1 to [0, c̃_s0]).
    #[inline]
    pub fn k_sum_at(&self, c1: f64) -> f64 {
        if c1 <= 0.0 {
            self.k_sum0
        } else {
            self.k_sum(c1)
        }
    }

    /// ΣK of state `s`: the caller's `s.k_sum` when it has one (which must be `k_sum(s.c1)`),
    /// else `k_sum_at(s.c1)`; the same bits either way.
    #[inline]
    pub fn k_sum_of(&self, s: &BasalState) -> f64 {
        s.k_sum.unwrap_or_else(|| self.k_sum_at(s.c1))
    }

    /// K1 + K2 + K3 (Eq. 5) at snowball fraction c1.
    pub fn k_sum(&self, c1: f64) -> f64 {
        let (k1, k2, k3) = self.k_parts(c1);
        k1 + k2 + k3
    }

    /// (K1, K2, K3) of Eq. 5.
    pub fn k_parts(&self, c1: f64) -> (f64, f64, f64) {
        let c1 = c1.clamp(0.0, self.cs0);
        let cs = self.cs0 - c1;
        let g01 = g0(c1, self.c_star);
        let g0s = g0(cs, self.c_star);
        let k1 = A_COLL * (1.0 + self.e_s) / (1.0 - self.e_s).sqrt()
            * cs
            * cs
            * g0s
            * self.d_ratio
            * self.d_ratio
            / g01;
        let k2 = A_COLL * (1.0 + self.e_1) / (1.0 - self.e_1).sqrt() * c1 * c1 * g01;
        let k3 = 1.0 / (3.0 * g01 * (15.0 * std::f64::consts::PI * (1.0 - self.e_1)).sqrt());
        (k1, k2, k3)
    }

    /// A′ = 0.4 (h/d_p1) √(ρ_m/(ρ_p1 ΣK)): shear speed per √(g h cosθ) per s (docs/MODEL.md §3).
    #[inline]
    fn a_prime(&self, h: f64, s: &BasalState) -> f64 {
        0.4 * (h / self.d_p1) * self.sqrt_cs0_over_ksum(s)
    }

    /// Effective friction μ_b and the shear part of the speed U − u_s (m/s), regularised form.
    pub fn regularised(&self, s: &BasalState) -> (f64, f64) {
        let vg = (G * max(s.h, 1e-9) * s.cos_theta).sqrt();
        let x = s.speed.abs() / vg;
        let (a, b, bb) = (self.a, self.b, self.big_b);
        if x <= (b - a) / bb {
            return (a + bb * x, 0.0);
        }
        let ap = self.a_prime(max(s.h, 1e-9), s);
        let q = ap * bb;
        let sq = 0.5 * (-q + (q * q + 4.0 * (bb * x - b + a)).sqrt());
        (b + sq * sq, vg * ap * sq)
    }

    /// Dimensionless slip speed U_s1 of Eqs. 13 + 14 (printed form; negative below α tan δ).
    pub fn us1_printed(&self, tan_theta: f64) -> f64 {
        // Eq. 13 + 14 sum to (tanθ − α tanδ) / (B √tanθ).
        (tan_theta - self.alpha * self.tan_delta) / (self.big_b * max(tan_theta, 1e-12).sqrt())
    }

    /// K of Eq. 11 (uniform-flow reading).
    pub fn k_uniform(&self, h: f64, tan_theta: f64, c1: f64) -> f64 {
        self.k_uniform_ks(h, tan_theta, self.k_sum(c1))
    }

    /// `k_uniform` with ΣK given.
    #[inline]
    fn k_uniform_ks(&self, h: f64, tan_theta: f64, k_sum: f64) -> f64 {
        let r = h / self.d_p1;
        self.cs0 / k_sum
            * r
            * r
            * max(
                1.0 - self.alpha * self.tan_phi_s / max(tan_theta, 1e-12),
                0.0,
            )
    }

    /// Weight of Eq. 10 in the paper form at slope tanθ: 0 at and below α tanδ (plug law only),
    /// 1 from `tan_handover` up (Eq. 10 only), linear in tanθ between.
    #[inline]
    pub fn paper_weight(&self, tan_theta: f64) -> f64 {
        ((tan_theta - self.a) / (self.tan_handover - self.a)).clamp(0.0, 1.0)
    }

    /// Coefficient c of Eq. 10 written as μ_b = c U²: c = f/(g h cosθ), f = (0.4√K + U_s1)⁻²,
    /// U_s1 floored at `us1_floor` (only ever used where `paper_weight` < 1).
    #[inline]
    fn eq10_coefficient(&self, s: &BasalState) -> f64 {
        let us1 = max(self.us1_printed(s.tan_theta), self.us1_floor);
        let k = self.k_uniform_ks(s.h, s.tan_theta, self.k_sum_of(s));
        1.0 / ((0.4 * k.sqrt() + us1).powi(2) * G * max(s.h, 1e-9) * s.cos_theta)
    }

    /// The paper form: μ_b = (1 − w)(a + B U/√(g h cosθ)) + w (y + f U²/(g h cosθ)), w =
    /// `paper_weight`, y the yield (0, or a with `paper_yield`). For tanθ ≥ `tan_handover` and
    /// y = 0 this is Eq. 9–10 exactly, i.e. μ_b = tanθ (U/U_eq)² with U_eq the uniform speed of
    /// Eqs. 9–14; continuous in θ and U, non-decreasing in U.
    pub fn paper(&self, s: &BasalState) -> f64 {
        let w = self.paper_weight(s.tan_theta);
        let mut mu = 0.0;
        if w > 0.0 {
            // The yield added last: with y = 0 the sum keeps Eq. 10's bits.
            mu += w * self.eq10_coefficient(s) * s.speed * s.speed + w * self.yield_a;
        }
        if w < 1.0 {
            let vg = (G * max(s.h, 1e-9) * s.cos_theta).sqrt();
            mu += (1.0 - w) * (self.a + self.big_b * s.speed.abs() / vg);
        }
        mu
    }

    /// Effective friction coefficient in the configured form.
    #[inline]
    pub fn mu(&self, s: &BasalState) -> f64 {
        match self.form {
            ResistanceForm::Regularised => self.regularised(s).0,
            ResistanceForm::Paper => self.paper(s),
        }
    }

    /// Yield coefficient at rest: α tan δ (regularised); in the paper form the plug law's share
    /// (1 − w) α tan δ (Eq. 10 has none: τ_b → 0 as U → 0).
    pub fn mu_static_at(&self, tan_theta: f64) -> f64 {
        match self.form {
            ResistanceForm::Regularised => self.a,
            ResistanceForm::Paper => self.paper_mu0(self.paper_weight(tan_theta)),
        }
    }

    /// The paper form's yield coefficient at weight w: (1 − w) a + w y.
    #[inline]
    fn paper_mu0(&self, w: f64) -> f64 {
        (1.0 - w) * self.a + w * self.yield_a
    }

    /// Depth-mean shear rate γ̄ = (5/3)(U − u_s)/h (1/s); zero in the plug regime.
    pub fn mean_shear_rate(&self, s: &BasalState) -> f64 {
        match self.form {
            ResistanceForm::Regularised => 5.0 / 3.0 * self.regularised(s).1 / max(s.h, 1e-9),
            ResistanceForm::Paper => {
                // Eq. 5 is Bagnold's (stress ∝ (∂u/∂z)²), which is why Eq. 9 is ∝ U²: at given
                // θ, h, c1 the profile is the uniform one scaled by U/U_eq, so the shear part of
                // U is its uniform-flow share 0.4√K/(U_s1 + 0.4√K).
                let k = self.k_uniform_ks(s.h, s.tan_theta, self.k_sum_of(s));
                if k <= 0.0 {
                    return 0.0;
                }
                let sk = 0.4 * k.sqrt();
                let us1 = max(self.us1_printed(s.tan_theta), self.us1_floor);
                5.0 / 3.0 * s.speed.abs() * sk / (us1 + sk) / max(s.h, 1e-9)
            }
        }
    }

    /// Speed of uniform flow at slope θ (rad), slope-normal depth h, snowball fraction c1 (Eqs.
    /// 9–14): U = u*(U_s1 + 0.4 √K), u* = √(g h sinθ).
    pub fn uniform_speed(&self, theta: f64, h: f64, c1: f64) -> f64 {
        let t = theta.tan();
        let ustar = (G * h * theta.sin()).sqrt();
        ustar * (self.us1_printed(t) + 0.4 * self.k_uniform(h, t, c1).sqrt())
    }

    /// Slope below which a slow flow is a plug (deposition may act there): tan θ ≤ α tan φ_s.
    pub fn plug_tan(&self) -> f64 {
        self.b
    }
}

impl FrictionLaw for GranularLaw {
    #[inline]
    fn mu(&self, s: &BasalState) -> f64 {
        GranularLaw::mu(self, s)
    }

    #[inline]
    fn mu_static(&self, s: &BasalState) -> f64 {
        self.mu_static_at(s.tan_theta)
    }

    #[inline]
    fn implicit_momentum(&self, m_star: f64, a: f64, w: f64, s: &BasalState) -> f64 {
        match self.form {
            ResistanceForm::Regularised => self.regularised_implicit(m_star, a, w, s),
            ResistanceForm::Paper => self.paper_implicit(m_star, a, w, s),
        }
    }

    #[inline]
    fn mu4(&self, s: &BasalLanes) -> f64x4 {
        match (self.form, self.k_sum4(s)) {
            (ResistanceForm::Paper, Some(ks)) => self.paper_mu4(s, ks),
            (ResistanceForm::Regularised, Some(ks)) => self.regularised_mu4(s, ks),
            _ => f64x4::from_array(std::array::from_fn(|l| GranularLaw::mu(self, &s.lane(l)))),
        }
    }

    #[inline]
    fn implicit_momentum4(&self, m_star: f64x4, a: f64x4, w: f64x4, s: &BasalLanes) -> f64x4 {
        let Some(ks) = self.k_sum4(s) else {
            return each_lane(self, m_star, a, w, s);
        };
        match self.form {
            ResistanceForm::Regularised => self.regularised_implicit4(m_star, a, w, s, ks),
            ResistanceForm::Paper => self.paper_implicit4(m_star, a, w, s, ks),
        }
    }
}

impl GranularLaw {
    /// Closed-form backward-Euler step for the paper form: μ_b = μ0 + p·m + q·m² in the momentum
    /// m (speed m·w), so m + imp·μ_b = m* is a quadratic with one positive root.
    fn paper_implicit(&self, m_star: f64, imp: f64, w: f64, s: &BasalState) -> f64 {
        let wt = self.paper_weight(s.tan_theta);
        let mu0 = self.paper_mu0(wt);
        let r = m_star - imp * mu0;
        if r <= 0.0 {
            return 0.0;
        }
        let (mut p, mut q) = (0.0, 0.0);
        if wt < 1.0 {
            p = (1.0 - wt) * self.big_b * w / (G * max(s.h, 1e-9) * s.cos_theta).sqrt();
        }
        if wt > 0.0 {
            q = wt * self.eq10_coefficient(s) * w * w;
        }
        let lin = 1.0 + imp * p;
        2.0 * r / (lin + (lin * lin + 4.0 * imp * q * r).sqrt())
    }

    /// Closed-form backward-Euler step for the regularised law. With x = m·w/V_g the law is
    /// linear in x in the plug regime (μ = a + Bx) and, in the shear regime, x is a quadratic in
    /// the shear variable s (Bx = s² + A′B s + b − a, μ = b + s²); both give a quadratic.
    fn regularised_implicit(&self, m_star: f64, imp: f64, w: f64, s: &BasalState) -> f64 {
        let l = self;
        if m_star <= imp * l.a {
            return 0.0;
        }
        let vg = (G * max(s.h, 1e-9) * s.cos_theta).sqrt();
        let (a, b, bb) = (l.a, l.b, l.big_b);
        // Plug: m (1 + imp·B·w/V_g) = m* − imp·a.
        let m = (m_star - imp * a) / (1.0 + imp * bb * w / vg);
        let x0 = (b - a) / bb;
        if m * w / vg <= x0 {
            return m;
        }
        // Shear: c (s² + q s + b − a) + imp (b + s²) = m*, c = V_g/(w B), q = A′B.
        let q = 0.4 * (max(s.h, 1e-9) / l.d_p1()) * l.sqrt_cs0_over_ksum(s) * bb;
        let c = vg / (w * bb);
        let qa = c + imp;
        let qb = c * q;
        let qc = c * (b - a) + imp * b - m_star;
        // qc < 0 here (the plug root overshot x0); the positive root, without cancellation.
        let sq = 2.0 * (-qc) / (qb + (qb * qb - 4.0 * qa * qc).sqrt());
        c * (sq * sq + q * sq + b - a)
    }

    /// `k_sum_of` in four lanes: the caller's ΣK where it gives them, the cache where no lane
    /// carries snowballs; `None` otherwise (the lanes then go one by one).
    #[inline]
    fn k_sum4(&self, s: &BasalLanes) -> Option<f64x4> {
        match s.k_sum {
            Some(ks) => Some(ks),
            None if s.c1.simd_le(f64x4::splat(0.0)).all() => Some(f64x4::splat(self.k_sum0)),
            None => None,
        }
    }

    /// `sqrt_cs0_over_ksum` in four lanes, ΣK `ks` (`k_sum4`).
    #[inline]
    fn sqrt_cs0_over_ksum4(&self, s: &BasalLanes, ks: f64x4) -> f64x4 {
        let cached = f64x4::splat(self.sqrt_cs0_ksum0);
        match s.k_sum {
            None => cached,
            Some(_) => {
                s.c1.simd_le(f64x4::splat(0.0))
                    .select(cached, (f64x4::splat(self.cs0) / ks).sqrt())
            }
        }
    }

    /// `regularised_implicit` in four lanes, ΣK `ks` (`k_sum4`): both regimes computed in every
    /// lane, the one the scalar code takes selected, each with its operations in their order.
    #[inline]
    fn regularised_implicit4(
        &self,
        m_star: f64x4,
        imp: f64x4,
        w: f64x4,
        s: &BasalLanes,
        ks: f64x4,
    ) -> f64x4 {
        let l = self;
        let splat = f64x4::splat;
        let (zero, one) = (splat(0.0), splat(1.0));
        let stopped = m_star.simd_le(imp * splat(l.a));
        let h = max4(s.h, splat(1e-9));
        let vg = (splat(G) * h * s.cos_theta).sqrt();
        let (a, b, bb) = (splat(l.a), splat(l.b), splat(l.big_b));
        let m = (m_star - imp * a) / (one + imp * bb * w / vg);
        let plug = (m * w / vg).simd_le(splat((l.b - l.a) / l.big_b));
        let q = splat(0.4) * (h / splat(l.d_p1())) * l.sqrt_cs0_over_ksum4(s, ks) * bb;
        let c = vg / (w * bb);
        let qa = c + imp;
        let qb = c * q;
        let qc = c * (b - a) + imp * b - m_star;
        let sq = splat(2.0) * -qc / (qb + (qb * qb - splat(4.0) * qa * qc).sqrt());
        let shear = c * (sq * sq + q * sq + b - a);
        stopped.select(zero, plug.select(m, shear))
    }

    /// `regularised(s).0` in four lanes, ΣK given: both regimes in every lane, each with its
    /// operations in their order, the plug test as a select.
    fn regularised_mu4(&self, s: &BasalLanes, ks: f64x4) -> f64x4 {
        let splat = f64x4::splat;
        let h = max4(s.h, splat(1e-9));
        let vg = (splat(G) * h * s.cos_theta).sqrt();
        let x = s.speed.abs() / vg;
        let (a, b, bb) = (splat(self.a), splat(self.b), splat(self.big_b));
        let plug = x.simd_le(splat((self.b - self.a) / self.big_b));
        let ap = splat(0.4) * (h / splat(self.d_p1)) * self.sqrt_cs0_over_ksum4(s, ks);
        let q = ap * bb;
        let sq = splat(0.5) * (-q + (q * q + splat(4.0) * (bb * x - b + a)).sqrt());
        plug.select(a + bb * x, b + sq * sq)
    }

    /// What both four-lane paper-form functions need, in the scalar code's operations and
    /// order: the weight w (`paper_weight`: f64::clamp(x, 0, 1) raises x to 0 where below, then
    /// lowers it to 1, NaN kept, which is what max4 and min4 do), the floored depth, and Eq. 10's
    /// coefficient (`eq10_coefficient` with `us1_printed` and `k_uniform_ks`), ΣK `ks`.
    #[inline(always)]
    fn paper_parts4(&self, s: &BasalLanes, ks: f64x4) -> (f64x4, f64x4, f64x4) {
        let splat = f64x4::splat;
        let (zero, one) = (splat(0.0), splat(1.0));
        let tan = s.tan_theta;
        let x = (tan - splat(self.a)) / splat(self.tan_handover - self.a);
        let wt = min4(max4(x, zero), one);
        let h = max4(s.h, splat(1e-9));
        let tan_floor = max4(tan, splat(1e-12));
        let us1 =
            (tan - splat(self.alpha * self.tan_delta)) / (splat(self.big_b) * tan_floor.sqrt());
        let us1 = max4(us1, splat(self.us1_floor));
        let rd = s.h / splat(self.d_p1);
        let k = splat(self.cs0) / ks
            * rd
            * rd
            * max4(one - splat(self.alpha * self.tan_phi_s) / tan_floor, zero);
        let t = splat(0.4) * k.sqrt() + us1;
        (wt, h, one / (t * t * splat(G) * h * s.cos_theta))
    }

    /// `paper` in four lanes, ΣK given: its operations in its order, its branches as selects
    /// (adding +0 where a branch is not taken leaves its sum's bits as they were, μ ≥ 0).
    fn paper_mu4(&self, s: &BasalLanes, ks: f64x4) -> f64x4 {
        let splat = f64x4::splat;
        let (zero, one) = (splat(0.0), splat(1.0));
        let (wt, h, eq10) = self.paper_parts4(s, ks);
        let sheared = wt * eq10 * s.speed * s.speed + wt * splat(self.yield_a);
        let mu = zero + wt.simd_gt(zero).select(sheared, zero);
        let vg = (splat(G) * h * s.cos_theta).sqrt();
        let plug = (one - wt) * (splat(self.a) + splat(self.big_b) * s.speed.abs() / vg);
        mu + wt.simd_lt(one).select(plug, zero)
    }

    /// `paper_implicit` in four lanes, ΣK `ks` (`k_sum4`): both of the law's terms computed in
    /// every lane and kept where the scalar code computes them, each with its operations in
    /// their order (`eq10_coefficient`, `us1_printed`, `k_uniform_ks`, `paper_weight`'s clamp).
    #[inline]
    fn paper_implicit4(
        &self,
        m_star: f64x4,
        imp: f64x4,
        w: f64x4,
        s: &BasalLanes,
        ks: f64x4,
    ) -> f64x4 {
        let splat = f64x4::splat;
        let (zero, one) = (splat(0.0), splat(1.0));
        let (wt, h, eq10) = self.paper_parts4(s, ks);
        let mu0 = (one - wt) * splat(self.a) + wt * splat(self.yield_a);
        let r = m_star - imp * mu0;
        let p = (one - wt) * splat(self.big_b) * w / (splat(G) * h * s.cos_theta).sqrt();
        let q = wt * eq10 * w * w;
        let p = wt.simd_lt(one).select(p, zero);
        let q = wt.simd_gt(zero).select(q, zero);
        let lin = one + imp * p;
        let m = splat(2.0) * r / (lin + (lin * lin + splat(4.0) * imp * q * r).sqrt());
        r.simd_le(zero).select(zero, m)
    }
}

/// Snow-temperature factor E_T = exp(−|T_s|/a) (Eq. 18), T_s and a in °C.
pub fn temperature_factor(t_s_c: f64, a_c: f64) -> f64 {
    (-t_s_c.abs() / a_c).exp()
}

/// Snowball fraction c1 from the number density relative to fresh snow, ν = n∞/n_b (Eq. 19
/// inverted): c1 = c̃_s0 (1 − ν) / (1 − (d_ps/d_p1)³), clipped to [0, c̃_s0].
#[inline]
pub fn c1_of_nu(nu: f64, cs0: f64, d_ratio: f64) -> f64 {
    (cs0 * (1.0 - nu) / (1.0 - d_ratio.powi(3))).clamp(0.0, cs0)
}

/// Number density of fresh snow n_b = 6 c̃_s0 / (π d_ps³) (m⁻³).
pub fn fresh_number_density(cs0: f64, d_ps: f64) -> f64 {
    6.0 * cs0 / (std::f64::consts::PI * d_ps.powi(3))
}

/// Exact update of ν = n∞/n_b over dt at constant shear rate (Eq. 17):
/// bulk fraction: ν e^{−(4/π) c̃_s0 E_T γ̄ dt}; particle volume (V = c̃_s0 ν): logistic decay.
#[inline]
pub fn flocculate(nu: f64, gamma: f64, e_t: f64, cs0: f64, dt: f64, v: FlocculationVolume) -> f64 {
    let k = 4.0 / std::f64::consts::PI * cs0 * e_t * gamma * dt;
    match v {
        FlocculationVolume::BulkFraction => nu * (-k).exp(),
        FlocculationVolume::ParticleVolume => nu / (1.0 + k * nu),
    }
}

impl GranularLaw {
    pub fn cs0(&self) -> f64 {
        self.cs0
    }
    pub fn d_ratio(&self) -> f64 {
        self.d_ratio
    }
    pub fn d_p1(&self) -> f64 {
        self.d_p1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_coll_is_its_formula() {
        let f = 4.0 * 15f64.sqrt() / (75.0 * std::f64::consts::PI.sqrt());
        assert!((A_COLL - f).abs() <= f64::EPSILON * f, "{A_COLL} vs {f}");
    }

    fn dry() -> GranularLaw {
        GranularParams::default().law()
    }
    fn wet() -> GranularLaw {
        GranularParams {
            phi_prime: 0.125,
            delta_deg: 5.0,
            ..Default::default()
        }
        .law()
    }
    fn state(h: f64, speed: f64, theta_deg: f64, c1: f64) -> BasalState {
        let t = theta_deg.to_radians();
        BasalState {
            h,
            speed,
            cos_theta: t.cos(),
            tan_theta: t.tan(),
            c1,
            k_sum: None,
        }
    }

    #[test]
    fn constants_of_model_md() {
        let d = dry();
        assert!((d.alpha - 0.833).abs() < 5e-4, "alpha {}", d.alpha);
        assert!((d.big_b - 0.083).abs() < 5e-4, "B dry {}", d.big_b);
        assert!((wet().big_b - 0.259).abs() < 5e-4, "B wet {}", wet().big_b);
        let phi_s = (d.b / d.alpha).atan().to_degrees();
        assert!((phi_s - 43.2).abs() < 0.05, "phi_s {phi_s}");
    }

    #[test]
    fn uniform_flow_speeds_of_model_md() {
        // docs/MODEL.md §6, H = 2.5 m, c1 = 0, printed to 0.1 m/s.
        for (law, expect) in [(dry(), [30.5, 39.9, 106.8]), (wet(), [9.0, 12.0, 72.9])] {
            for (th, e) in [30.0f64, 38.0, 45.0].iter().zip(expect) {
                let u = law.uniform_speed(th.to_radians(), 2.5, 0.0);
                assert!((u - e).abs() < 0.051, "{th}°: {u} vs {e}");
            }
        }
    }

    #[test]
    fn mu_at_uniform_equilibrium_is_tan_theta() {
        for law in [dry(), wet()] {
            for th in [20.0f64, 30.0, 38.0, 45.0, 50.0] {
                for c1 in [0.0, 0.1, 0.3] {
                    let u = law.uniform_speed(th.to_radians(), 2.5, c1);
                    let mu = law.regularised(&state(2.5, u, th, c1)).0;
                    assert!(
                        (mu - th.to_radians().tan()).abs() < 1e-9,
                        "{th}° c1 {c1}: {mu}"
                    );
                }
            }
        }
    }

    #[test]
    fn f_identity_of_eq10() {
        for (k, u1) in [(123.4f64, 5.6f64), (0.0, 3.0), (1e4, 0.1)] {
            let lhs = 4.0 / 25.0 * k + 0.8 * k.sqrt() * u1 + u1 * u1;
            assert!((lhs - (0.4 * k.sqrt() + u1).powi(2)).abs() < 1e-9 * lhs.max(1.0));
        }
    }

    #[test]
    fn mu_continuous_and_monotone_in_speed() {
        for law in [dry(), wet()] {
            for c1 in [0.0, 0.2, 0.45] {
                let h = 1.7;
                let vg = (G * h * 40f64.to_radians().cos()).sqrt();
                let x0 = (law.b - law.a) / law.big_b;
                let at = |x: f64| law.regularised(&state(h, x * vg, 40.0, c1)).0;
                // Continuous across the plug/shear boundary.
                assert!((at(x0 * (1.0 - 1e-9)) - at(x0 * (1.0 + 1e-9))).abs() < 1e-7);
                let mut prev = -1.0;
                for k in 0..2000 {
                    let mu = at(k as f64 * 0.05);
                    assert!(mu >= prev, "not monotone at x = {}", k as f64 * 0.05);
                    prev = mu;
                }
            }
        }
    }

    #[test]
    fn flat_ground_is_finite_and_rigid() {
        // tanθ < α tanδ where the printed slip law is singular: finite resistance, plug regime.
        let law = dry();
        let s = state(2.0, 10.0, 0.0, 0.0);
        let (mu, shear) = law.regularised(&s);
        assert!(mu.is_finite() && mu > law.a && shear == 0.0);
        // Rigid-body deceleration g(a + B U/√(gh)) = g a + λ U with λ = B √(g/h).
        let lam = law.big_b * (G / 2.0).sqrt();
        assert!((G * mu - (G * law.a + lam * 10.0)).abs() < 1e-12);
        assert!(law.us1_printed(0.0).is_finite() && law.us1_printed(0.0) < 0.0);
        assert!(law.paper(&s).is_finite());
    }

    fn paper(l: GranularLaw) -> GranularLaw {
        GranularLaw {
            form: ResistanceForm::Paper,
            ..l
        }
    }

    /// From the hand-over slope up the paper form is Eq. 9–10 as printed: μ_b = f U²/(g h cosθ)
    /// with f = (0.4√K + U_s1)⁻², i.e. tanθ·(U/U_eq)² (so μ_b = tanθ exactly at uniform flow).
    #[test]
    fn paper_form_is_eq10_as_printed() {
        for law in [paper(dry()), paper(wet())] {
            for th in [10.0f64, 30.0, 38.0, 40.0, 45.0, 50.0] {
                assert!(th.to_radians().tan() > law.tan_handover);
                for c1 in [0.0, 0.1, 0.45] {
                    let t = th.to_radians();
                    let u_eq = law.uniform_speed(t, 2.5, c1);
                    for u in [0.0, 5.0, u_eq, 80.0] {
                        let k = law.k_uniform(2.5, t.tan(), c1);
                        let f = 1.0 / (0.4 * k.sqrt() + law.us1_printed(t.tan())).powi(2);
                        let want = f * u * u / (G * 2.5 * t.cos());
                        let mu = law.mu(&state(2.5, u, th, c1));
                        assert!((mu - want).abs() <= 1e-12 * want.max(1.0), "{th}° {u}");
                        let scaled = t.tan() * (u / u_eq).powi(2);
                        assert!((mu - scaled).abs() <= 1e-9 * scaled.max(1.0));
                    }
                }
            }
        }
    }

    /// Where `reads_k_sum` says no, μ_b, the backward-Euler step (from any m* up to the state's
    /// momentum) and the shear rate have the same bits under two very different ΣK, in both
    /// forms and both lane widths; and it says yes somewhere in each form (the test would pass
    /// vacuously otherwise), with the ΣK then changing the result.
    #[test]
    fn a_state_that_does_not_read_k_sum_ignores_it() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for law in [dry(), wet(), paper(dry()), paper(wet())] {
            let (mut skipped, mut read) = (0, 0);
            for _ in 0..20_000 {
                let h = rng.random_range(0.01..6.0);
                let th: f64 = rng.random_range(0.0..60.0);
                let speed = rng.random_range(0.0..80.0);
                let s = state(h, speed, th, rng.random_range(0.0..0.5));
                let with = |ks: f64| BasalState {
                    k_sum: Some(ks),
                    ..s
                };
                let (lo, hi) = (with(0.05), with(40.0));
                let rr = 1.0 + rng.random_range(0.0..0.3);
                let (w, m_star) = (rr / h, speed * h / rr);
                let imp = rng.random_range(1e-4..0.5) * G * h / rr;
                let outs = |x: &BasalState| {
                    let lanes = BasalLanes {
                        h: f64x4::splat(x.h),
                        speed: f64x4::splat(x.speed),
                        cos_theta: f64x4::splat(x.cos_theta),
                        tan_theta: f64x4::splat(x.tan_theta),
                        c1: f64x4::splat(x.c1),
                        k_sum: x.k_sum.map(f64x4::splat),
                    };
                    let sp = f64x4::splat;
                    [
                        law.mu(x),
                        law.implicit_momentum(m_star, imp, w, x),
                        law.implicit_momentum(0.5 * m_star, imp, w, x),
                        law.mean_shear_rate(x),
                        law.mu4(&lanes).as_array()[0],
                        law.implicit_momentum4(sp(m_star), sp(imp), sp(w), &lanes)
                            .as_array()[0],
                    ]
                    .map(f64::to_bits)
                };
                if law.reads_k_sum(&s) {
                    read += 1;
                } else {
                    skipped += 1;
                    assert_eq!(outs(&lo), outs(&hi), "{:?} {s:?}", law.form);
                }
            }
            assert!(
                skipped > 1000 && read > 100,
                "{:?}: {skipped} {read}",
                law.form
            );
        }
        // Where it reads ΣK, ΣK matters: a fast sheared state on 45°.
        for law in [dry(), paper(dry())] {
            let s = state(2.5, 60.0, 45.0, 0.2);
            assert!(law.reads_k_sum(&s));
            let mu = |ks: f64| {
                law.mu(&BasalState {
                    k_sum: Some(ks),
                    ..s
                })
            };
            assert_ne!(mu(0.05), mu(40.0), "{:?}", law.form);
        }
    }

    /// `paper_yield` keeps the plug law's α tanδ at every slope: μ_b(U → 0) = a above the
    /// hand-over (0 without it), the sheared part Eq. 10's, so uniform flow runs at
    /// U_eq √((tanθ − a)/tanθ); the backward-Euler step stops a cell whose momentum the yield
    /// takes within the step and agrees with the law (m + imp μ_b(m) = m*). Off, the law is
    /// the paper's to the bit; with form = "regularised" the key is refused by name.
    #[test]
    fn paper_yield_is_a_coulomb_term_on_alpha_tan_delta() {
        let params = |paper_yield| GranularParams {
            form: ResistanceForm::Paper,
            paper_yield,
            ..Default::default()
        };
        let (plain, yielded) = (params(false).law(), params(true).law());
        assert_eq!(plain, paper(dry()));
        for th in [10.0f64, 30.0, 45.0] {
            let t = th.to_radians();
            assert_eq!(
                FrictionLaw::mu_static(&plain, &state(2.5, 0.0, th, 0.0)),
                0.0
            );
            let rest = FrictionLaw::mu_static(&yielded, &state(2.5, 0.0, th, 0.0));
            assert!((rest - yielded.a).abs() < 1e-15, "{th}°: {rest}");
            for u in [0.0, 5.0, 30.0] {
                let s = state(2.5, u, th, 0.1);
                let d = yielded.mu(&s) - plain.mu(&s);
                assert!((d - yielded.a).abs() < 1e-12, "{th}° {u}: {d}");
            }
            // Uniform flow: μ_b = tanθ at U_eq √((tanθ − a)/tanθ).
            let u = plain.uniform_speed(t, 2.5, 0.1) * ((t.tan() - yielded.a) / t.tan()).sqrt();
            let mu = yielded.mu(&state(2.5, u, th, 0.1));
            assert!((mu - t.tan()).abs() < 1e-9, "{th}°: {mu}");
            // The implicit step: stopped within the step, else the root of the law.
            let s = state(2.5, 0.0, th, 0.1);
            let imp = 0.1 * G * 2.5 * t.cos();
            assert_eq!(
                yielded.implicit_momentum(0.9 * imp * yielded.a, imp, 1.0 / 2.5, &s),
                0.0
            );
            assert!(plain.implicit_momentum(0.9 * imp * yielded.a, imp, 1.0 / 2.5, &s) > 0.0);
            let m_star = 20.0;
            let m = yielded.implicit_momentum(m_star, imp, 1.0 / 2.5, &s);
            let mu = yielded.mu(&state(2.5, m / 2.5, th, 0.1));
            assert!((m + imp * mu - m_star).abs() < 1e-9 * m_star, "{th}°: {m}");
        }
        let e = GranularParams {
            paper_yield: true,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.0.contains("friction.paper_yield"), "{}", e.0);
    }

    /// Shear is decided by slope alone in the paper form (the paper's tanθ > α tanφ_s), at any
    /// speed; the regularised form needs U > √(g h cosθ)(b − a)/B (≈ 38 m/s dry at 45°, 2.5 m).
    #[test]
    fn paper_form_shears_above_the_plug_slope_at_any_speed() {
        let (p, r) = (paper(dry()), dry());
        let b_deg = p.b.atan().to_degrees();
        for u in [1.0, 10.0, 30.0] {
            assert!(p.mean_shear_rate(&state(2.5, u, 45.0, 0.0)) > 0.0);
            assert_eq!(r.mean_shear_rate(&state(2.5, u, 45.0, 0.0)), 0.0);
            assert_eq!(p.mean_shear_rate(&state(2.5, u, b_deg - 0.01, 0.0)), 0.0);
        }
        assert_eq!(p.mean_shear_rate(&state(2.5, 0.0, 45.0, 0.0)), 0.0);
    }

    /// The continuation: pure plug law a + BX at and below tanθ = α tanδ (where the printed U_s1
    /// is ≤ 0), pure Eq. 10 from the hand-over slope up, continuous in θ across both ends and in
    /// U, non-decreasing in U everywhere; the yield at rest goes from a to 0 continuously.
    #[test]
    fn paper_form_continuation_is_continuous_and_monotone() {
        for law in [paper(dry()), paper(wet())] {
            assert!((law.us1_printed(law.tan_handover) - 0.5).abs() < 1e-12);
            let at = |t: f64, u: f64| {
                let th = t.atan().to_degrees();
                law.mu(&state(2.0, u, th, 0.0))
            };
            for u in [0.0, 0.5, 3.0, 20.0] {
                for t0 in [law.a, law.tan_handover] {
                    let (lo, hi) = (at(t0 * (1.0 - 1e-9), u), at(t0 * (1.0 + 1e-9), u));
                    assert!(
                        (lo - hi).abs() < 1e-6 * lo.max(1.0),
                        "t {t0} u {u}: {lo} {hi}"
                    );
                }
                let vg = (G * 2.0 * law.a.atan().cos()).sqrt();
                assert!((at(law.a, u) - (law.a + law.big_b * u / vg)).abs() < 1e-12);
                assert!((at(0.0, u) - (law.a + law.big_b * u / (2.0 * G).sqrt())).abs() < 1e-12);
            }
            for t in [
                0.0,
                law.a,
                0.5 * (law.a + law.tan_handover),
                law.tan_handover,
                1.0,
            ] {
                let mut prev = -1.0;
                for k in 0..400 {
                    let mu = at(t, k as f64 * 0.25);
                    assert!(
                        mu >= prev,
                        "not monotone at tanθ {t}, U {}",
                        k as f64 * 0.25
                    );
                    prev = mu;
                }
                let rest =
                    FrictionLaw::mu_static(&law, &state(2.0, 0.0, t.atan().to_degrees(), 0.0));
                assert!((rest - at(t, 0.0)).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn flocculation_matches_the_closed_form_and_bounds() {
        let (cs0, dr) = (0.56, 0.02);
        let e_t = temperature_factor(-2.0, 0.8);
        assert!((e_t - (-2.5f64).exp()).abs() < 1e-15);
        let (g, t) = (12.0, 3.0);
        let mut nu = 1.0;
        for _ in 0..300 {
            nu = flocculate(nu, g, e_t, cs0, t / 300.0, FlocculationVolume::BulkFraction);
        }
        let exact = (-(4.0 / std::f64::consts::PI) * cs0 * e_t * g * t).exp();
        assert!((nu - exact).abs() < 1e-12);
        for nu in [0.0, 0.3, 1.0, 1.5] {
            let c1 = c1_of_nu(nu, cs0, dr);
            assert!((0.0..=cs0).contains(&c1));
        }
        assert_eq!(c1_of_nu(1.0, cs0, dr), 0.0);
        assert!((fresh_number_density(0.56, 0.002) - 1.337e8).abs() < 1e5);
    }

    #[test]
    fn validation_names_keys() {
        let p = GranularParams {
            phi_prime: 0.0,
            ..Default::default()
        };
        assert!(p.validate().unwrap_err().0.contains("friction.phi_prime"));
        let p = GranularParams {
            cs_min: 0.6,
            ..Default::default()
        };
        assert!(p.validate().unwrap_err().0.contains("cs_min"));
        assert!(GranularParams::default().validate().is_ok());
    }
}
