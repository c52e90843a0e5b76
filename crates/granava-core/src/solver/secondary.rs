//! Secondary release areas (AvaFrame's `secRelArea`): each area's snow is added to the flow,
//! at rest and as fresh snow (ν = 1), the first time any of its cells holds a slope-normal depth
//! above its trigger. Only the cells of areas not yet triggered are looked at, once per step; a
//! scene without areas has no state here. What is released is booked in the budget
//! (`Budget::secondary_released_m3`) so the mass balance closes to round-off.

use super::Sim;
use crate::scene::Scene;

/// The areas' state over a run.
pub(super) struct SecState {
    /// Indices of the areas not yet triggered.
    pending: Vec<usize>,
    /// When each area was triggered (s).
    pub trigger_s: Vec<Option<f64>>,
    /// Volume of each area (m³, Σ H × cell area of its cells), released or not.
    pub volume_m3: Vec<f64>,
    /// Volume released so far (m³).
    pub released_m3: f64,
}

impl SecState {
    /// The state of `sc`'s areas, or none when it has none.
    pub(super) fn new(sc: &Scene, cos: &[f64], area: f64) -> Option<Self> {
        if sc.secondary.is_empty() {
            return None;
        }
        let volume_m3 = sc
            .secondary
            .iter()
            .map(|s| s.cells.iter().map(|&(c, h)| h / cos[c]).sum::<f64>() * area)
            .collect();
        Some(Self {
            pending: (0..sc.secondary.len()).collect(),
            trigger_s: vec![None; sc.secondary.len()],
            volume_m3,
            released_m3: 0.0,
        })
    }
}

impl Sim<'_> {
    /// Releases every pending area the flow has reached; returns whether any was. The caller
    /// then rebuilds the region around the new material and its statistics.
    pub(super) fn trigger_secondary(&mut self) -> bool {
        let Some(st) = self.sec.as_mut() else {
            return false;
        };
        if st.pending.is_empty() {
            return false;
        }
        let sc = self.sc;
        let (m, a) = (&self.m, &mut self.a);
        let area = m.dx * m.dx;
        let mut any = false;
        let mut k = 0;
        while k < st.pending.len() {
            let s = &sc.secondary[st.pending[k]];
            let reached = s
                .cells
                .iter()
                .any(|&(c, _)| a.h[c] * m.cos[c] > s.trigger_depth_m);
            if !reached {
                k += 1;
                continue;
            }
            let idx = st.pending.swap_remove(k);
            let mut vol = 0.0;
            for &(c, h) in &s.cells {
                let dh = h / m.cos[c];
                a.h[c] += dh;
                // The stage buffer too: in first order it must equal `a` outside the region
                // (the `sync` of `Sim::finish_pass_with`); in second order it is overwritten
                // before it is read.
                self.b.h[c] = a.h[c];
                if self.snow.n_on {
                    // Released snow is fresh: ν = 1.
                    self.snow.na[c] += dh;
                    self.snow.nb[c] = self.snow.na[c];
                }
                vol += dh;
            }
            st.released_m3 += vol * area;
            st.trigger_s[idx] = Some(self.t);
            any = true;
        }
        any
    }
}
