//! The drag of resistance areas (forest), as AvaFrame com1DFA's default `ResistanceModel` has
//! it (`avaframe/com1DFA/DFAfunctionsCython.pyx`, `computeResForce`, read at AvaFrame commit
//! 21e4b94 of 2025-11-13): a force per unit bed area τ_res = ρ c_res |u|² against the
//! slope-parallel velocity u, with the dimensionless `cResH` = 0.01 (`com1DFACfg.ini`). AvaFrame's earlier form,
//! F = ρ A c_res min(h, hRes) |u|² with c_res = ½ c_w d/s² (c_w = 0.5, d = 0.3 m stems at
//! s = 5 m spacing: 0.003 1/m; hRes = 10 m), is a stand of cylinders; 0.01 is that stand for a
//! flow about 3 m deep. The forest acts like a second Voellmy turbulence term with
//! ξ = g / c_res (981 m/s² for the default).
//!
//! Imports nothing: the solver applies it after the basal friction, in the same implicit step.

/// AvaFrame's default `cResH` (dimensionless).
pub const C_RES_DEFAULT: f64 = 0.01;

/// Backward Euler for the magnitude of the momentum under a drag ∝ |u|²: the m ≥ 0 with
/// `m + a·m² = m_star`, where `a` (s/m², momentum being m²/s) is the step's drag per unit
/// momentum squared (from the caller: dt · c_res · the momentum-to-speed factors). The root lies in [0, m_star]: the
/// drag slows a flow and can stop it in the limit, but never reverses it. The form
/// 2 m*/(1 + √(1 + 4 a m*)) avoids the cancellation of (−1 + √(1 + 4 a m*))/(2a).
#[inline]
pub fn drag_momentum(m_star: f64, a: f64) -> f64 {
    if m_star.is_nan() || m_star <= 0.0 {
        return 0.0;
    }
    2.0 * m_star / (1.0 + (1.0 + 4.0 * a * m_star).sqrt())
}
