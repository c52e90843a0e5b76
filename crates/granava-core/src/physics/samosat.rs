//! AvaFrame's samosAT friction law (com1DFA's default), as AvaFrame 2.x defines it
//! (`avaframe/com1DFA/DFAToolsCython.pyx`, `SamosATfric`; constants in `com1DFACfg.ini`;
//! docs/MODEL.md, "samosAT"):
//!
//!   τ_b = τ0 + σ μ (1 + Rs0/(Rs0 + Rs)) + ρ u² / D²,
//!   Rs = ρ u² / (σ + 0.001 Pa),   D = ln(max(h/R, 1))/κ + B,
//!
//! σ the basal normal stress ρ g_n h (Pa), h the slope-normal depth (m), u the slope-parallel
//! speed (m/s). As every law here it is written μ_b = τ_b/σ:
//!
//!   μ_b = τ0/σ + μ + μ Rs0/(Rs0 + Rs) + u²/(g_n h D²),
//!
//! which, unlike Coulomb's or Voellmy's, is not monotone in the speed: its Coulomb part falls
//! from 2μ at rest to μ as the flow speeds up. `implicit_momentum` therefore solves by a
//! monotone iteration that keeps the step's two properties (`basal`): it stops a flow, never
//! reverses it, and among several roots it takes the one that tends to the incoming momentum
//! as the step shrinks (the largest).

use super::basal::{BasalState, FrictionLaw, G};
use super::select::max;

/// The regularisation AvaFrame adds to σ in Rs (Pa), so that Rs stays finite on a film.
const SIGMA_FLOOR_PA: f64 = 0.001;

/// Fixed-point iterations at most in `implicit_momentum`; the contraction factor is the step's
/// a w |dμ_b/du| (≈ 0.06 for a 1 m layer at Δt = 0.1 s), so 64 is far more than round-off
/// needs except next to a tangency, where the last iterate still stops, never reverses.
const MAX_ITER: usize = 64;

/// The samosAT law with one parameter set and the flow density.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SamosatLaw {
    /// Coulomb coefficient μ (dimensionless).
    pub mu: f64,
    /// Yield stress τ0 (Pa).
    pub tau0_pa: f64,
    /// Reference Reynolds-like number Rs0 (dimensionless).
    pub rs0: f64,
    /// Kármán constant κ of the turbulent part (dimensionless).
    pub kappa: f64,
    /// Roughness length R (m).
    pub r_m: f64,
    /// Additive constant B of the logarithmic profile (dimensionless).
    pub b: f64,
    /// Flow density ρ (kg/m³): τ0 and AvaFrame's 0.001 Pa floor are stresses, the rest of the
    /// law is per unit ρ.
    pub rho: f64,
}

/// The parts of μ_b at one basal state that do not depend on the speed: μ_b(u) =
/// `c` + μ Rs0/(Rs0 + `k` u²) + `beta` u².
struct Parts {
    c: f64,
    k: f64,
    beta: f64,
}

impl SamosatLaw {
    fn parts(&self, s: &BasalState) -> Parts {
        // σ/ρ = g_n h: `cos_theta` is g_n/g (the curvature's normal stress where it is on).
        let gh = max(G * s.h * s.cos_theta, 1e-12);
        let d = (max(s.h / self.r_m, 1.0)).ln() / self.kappa + self.b;
        Parts {
            c: self.tau0_pa / (self.rho * gh) + self.mu,
            k: self.rho / (self.rho * gh + SIGMA_FLOOR_PA),
            beta: 1.0 / (gh * d * d),
        }
    }

    /// μ Rs0/(Rs0 + Rs): the part of the Coulomb friction that fades with the speed.
    #[inline]
    fn fading(&self, p: &Parts, speed: f64) -> f64 {
        self.mu * self.rs0 / (self.rs0 + p.k * speed * speed)
    }
}

impl FrictionLaw for SamosatLaw {
    #[inline]
    fn mu(&self, s: &BasalState) -> f64 {
        let p = self.parts(s);
        p.c + self.fading(&p, s.speed) + p.beta * s.speed * s.speed
    }

    #[inline]
    fn mu_static(&self, s: &BasalState) -> f64 {
        // At rest Rs = 0: τ0/σ + 2μ (written as `mu` at u = 0, for the same bits).
        let p = self.parts(s);
        p.c + self.fading(&p, 0.0)
    }

    /// m + a μ_b(m w) = m*. For a given fading part q the equation is Voellmy's quadratic,
    /// m(q) = 2r/(1 + √(1 + 4 b r)), r = m* − a(c + q), b = a β w²; m(q) falls with q and the
    /// fading part falls with the speed, so q ↦ fading(w m(q)) rises and its iterates from
    /// below climb to its least fixed point: the largest root m. q starts at the fading part
    /// at the incoming speed, below every fixed point (every root has m ≤ m*).
    fn implicit_momentum(&self, m_star: f64, a: f64, w: f64, s: &BasalState) -> f64 {
        let p = self.parts(s);
        let rest = self.fading(&p, 0.0);
        if m_star <= a * (p.c + rest) {
            return 0.0;
        }
        let bq = a * p.beta * w * w;
        let m_of = |q: f64| {
            // r > 0: every q is at most the fading part at rest, and m* > a (c + that).
            let r = m_star - a * (p.c + q);
            2.0 * r / (1.0 + (1.0 + 4.0 * bq * r).sqrt())
        };
        let mut q = self.fading(&p, m_star * w);
        let mut m = m_of(q);
        for _ in 0..MAX_ITER {
            let q_next = self.fading(&p, m * w);
            // Rising iterates: stop when they no longer rise (round-off reached).
            if q_next <= q {
                break;
            }
            q = q_next;
            m = m_of(q);
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn law() -> SamosatLaw {
        SamosatLaw {
            mu: 0.155,
            tau0_pa: 0.0,
            rs0: 0.222,
            kappa: 0.43,
            r_m: 0.05,
            b: 4.13,
            rho: 200.0,
        }
    }

    fn st(h: f64, speed: f64) -> BasalState {
        BasalState {
            h,
            speed,
            cos_theta: 0.8,
            tan_theta: 0.75,
            c1: 0.0,
            k_sum: None,
        }
    }

    /// τ_b = μ_b ρ g h cosθ against AvaFrame's formula worked by hand (ρ = 200 kg/m³,
    /// cosθ = 0.8, g = 9.81; σ = ρ g h cosθ; Rs = ρu²/(σ + 0.001); D = ln(max(h/R, 1))/κ + B;
    /// τ = τ0 + σμ(1 + Rs0/(Rs0 + Rs)) + ρu²/D²):
    /// 1. standard, h = 1, u = 10: σ = 1569.6, Rs = 20000/1569.601 = 12.742092,
    ///    D = ln 20/0.43 + 4.13 = 11.096819; τ = 243.288 × (1 + 0.222/12.964092)
    ///    + 20000/123.13940 = 247.45407 + 162.41760 = 409.87167 Pa.
    /// 2. standard, h = 0.02 < R (D = B = 4.13), u = 2: σ = 31.392, Rs = 800/31.393 = 25.483388;
    ///    τ = 4.86576 × (1 + 0.222/25.705388) + 800/17.0569 = 4.90778 + 46.90184 = 51.80962 Pa.
    /// 3. standard, h = 3, at rest: Rs = 0, τ = 2μσ = 0.31 × 4708.8 = 1459.728 Pa.
    /// 4. small (μ = 0.22) with τ0 = 100 Pa, h = 0.5, u = 20: σ = 784.8, Rs = 80000/784.801
    ///    = 101.93667, D = ln 10/0.43 + 4.13 = 9.484849; τ = 100 + 172.656 × (1 + 0.222/
    ///    102.15867) + 80000/89.963361 = 100 + 173.03120 + 889.26078 = 1162.29198 Pa.
    #[test]
    fn stress_is_avaframes_formula_by_hand() {
        let small = SamosatLaw {
            mu: 0.22,
            tau0_pa: 100.0,
            ..law()
        };
        for (l, h, u, tau) in [
            (law(), 1.0, 10.0, 409.87167),
            (law(), 0.02, 2.0, 51.80962),
            (law(), 3.0, 0.0, 1459.728),
            (small, 0.5, 20.0, 1162.29198),
        ] {
            let s = st(h, u);
            let got = l.mu(&s) * l.rho * G * h * 0.8;
            assert!(
                (got - tau).abs() < 1e-5,
                "h {h}, u {u}: {got} Pa, by hand {tau}"
            );
        }
        // At rest μ_b is 2μ + τ0/σ, the yield; far above the Coulomb part tends to μ.
        let s = st(0.5, 0.0);
        assert!((small.mu_static(&s) - (0.44 + 100.0 / 784.8)).abs() < 1e-12);
        assert_eq!(small.mu_static(&s), small.mu(&s));
    }

    /// The root m satisfies the backward-Euler equation, lies in (0, m*], and no larger root
    /// exists above it (g(m) = m + a μ_b(m w) − m* > 0 on a fine grid above).
    #[test]
    fn implicit_step_is_the_largest_root() {
        let l = law();
        for h in [1e-3, 0.02, 0.5, 3.0] {
            for (dt, m_star) in [(0.05, 0.01), (0.1, 1.0), (0.5, 10.0), (2.0, 60.0)] {
                let (w, s) = (1.0 / h, st(h, 0.0));
                let a = dt * G * h * 0.8;
                let m = l.implicit_momentum(m_star, a, w, &s);
                assert!((0.0..=m_star).contains(&m), "{h} {dt} {m_star}: {m}");
                let g = |m: f64| m + a * l.mu(&BasalState { speed: m * w, ..s }) - m_star;
                if m == 0.0 {
                    assert!(m_star <= a * l.mu_static(&s));
                    continue;
                }
                assert!(
                    g(m).abs() <= 1e-9 * m_star,
                    "{h} {dt} {m_star}: g = {}",
                    g(m)
                );
                for k in 1..=200 {
                    let mm = m + (m_star - m) * k as f64 / 200.0;
                    assert!(g(mm) > -1e-9 * m_star, "a root above {m} at {mm}");
                }
            }
        }
    }

    #[test]
    fn friction_stops_but_never_reverses() {
        let l = law();
        let s = st(1.0, 0.0);
        // μ_static = 2μ = 0.31: an impulse a·0.31 > m* stops the flow.
        assert_eq!(l.implicit_momentum(0.3, 1.0, 1.0, &s), 0.0);
        let m = l.implicit_momentum(5.0, 1.0, 1.0, &s);
        assert!(m > 0.0 && m < 5.0);
    }
}
