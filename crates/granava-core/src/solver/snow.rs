//! Snowballs, erosion and deposition inside the time loop (docs/MODEL.md §4–5; Eqs. 17–21, 25).
//!
//! The number density is carried as N = H·ν with ν = n∞/n_b (1 for fresh snow), a passive
//! scalar moved by the same face mass fluxes as H in every stage, upwinded, so a uniform ν stays
//! uniform and N stays ≥ 0 under the CFL limit. Once per step, after friction, each cell then
//! (1) flocculates ν exactly over dt at its depth-mean shear rate, (2) erodes the snow cover at
//! the head (entrained snow at rest, ν = 1, bed lowered), or (3) deposits a slow plug (the layer
//! decays as e^{−dt/ΔT}, bed raised). Every exchange is booked, so the mass and number budgets
//! close to round-off. A scene without these processes allocates nothing here.

use super::Sim;
use super::kernel::Flux;
use super::metric::{INTERIOR, LEFT_INSIDE, Metric, OUTSIDE};
use super::rows::Sp;
use crate::physics::granular::{
    FlocculationVolume, GranularLaw, c1_of_nu, flocculate, temperature_factor,
};
use crate::physics::processes::{deposition_keep, eroded_depth};
use crate::physics::{BasalState, Friction};
use crate::scene::Scene;

pub(super) struct SnowState {
    /// Any process on: the solver then runs friction, processes and statistics as three passes.
    pub active: bool,
    /// Snowballs tracked (granular law with flocculation).
    pub n_on: bool,
    erode_on: bool,
    deposit_on: bool,
    /// N = H·ν of the state `a` and of the stage buffer `b`.
    pub na: Vec<f64>,
    pub nb: Vec<f64>,
    /// ν = N/H of the stage being transported, over the region's halo (scratch).
    nu: Vec<f64>,
    /// ΣK(c1) per cell and the c1 it is for (NaN: none yet): a cell's friction and its
    /// flocculation in one step ask for the same ΣK (friction changes neither H nor N), two
    /// cube roots each time; see `memo_k_sum`.
    memo_c1: Vec<f64>,
    memo_ks: Vec<f64>,
    /// Erodible depth at the start and what is left (m, slope-normal).
    d_n: Vec<f64>,
    left: Vec<f64>,
    /// Eroded and deposited depth per cell, in H units (volume per horizontal area).
    eroded_h: Vec<f64>,
    pub deposit_h: Vec<f64>,
    pub peak_c1: Vec<f64>,
    pub max_c1: f64,
    pub max_c1_t: f64,
    /// Largest mass-weighted mean c1 of the moving snow over the run, and when.
    pub max_mean_c1: f64,
    pub max_mean_c1_t: f64,
    /// Largest and mass-weighted mean c1 of the moving material at the last step.
    pub cur_max_c1: f64,
    pub cur_mean_c1: f64,
    eroded_total: f64,
    deposit_total: f64,
    n_outflow: f64,
    n_flocc: f64,
    n_dep: f64,
    law: Option<GranularLaw>,
    e_t: f64,
    volume: FlocculationVolume,
    plug_tan: f64,
    h_min: f64,
    head_length: f64,
    u_min_erode: f64,
    u_min_dep: f64,
    relax: f64,
}

impl SnowState {
    pub fn new(sc: &Scene, h0: &[f64]) -> Self {
        let n = h0.len();
        let n_on = sc.flocculates();
        let erode_on = sc.erodes();
        let deposit_on = sc.deposits();
        let active = n_on || erode_on || deposit_on;
        let law = match &sc.friction {
            Friction::Granular(g) => Some(g.law),
            _ => None,
        };
        let alloc = |on: bool, v: f64| if on { vec![v; n] } else { Vec::new() };
        Self {
            active,
            n_on,
            erode_on,
            deposit_on,
            // The release is fresh snow: ν = 1, so N = H.
            na: if n_on { h0.to_vec() } else { Vec::new() },
            nb: alloc(n_on, 0.0),
            nu: alloc(n_on, 0.0),
            memo_c1: alloc(n_on && law.is_some(), f64::NAN),
            memo_ks: alloc(n_on && law.is_some(), 0.0),
            d_n: if erode_on {
                sc.erodible_depth.clone()
            } else {
                Vec::new()
            },
            left: if erode_on {
                sc.erodible_depth.clone()
            } else {
                Vec::new()
            },
            eroded_h: alloc(erode_on, 0.0),
            deposit_h: alloc(deposit_on, 0.0),
            peak_c1: vec![0.0; n],
            max_c1: 0.0,
            max_c1_t: 0.0,
            max_mean_c1: 0.0,
            max_mean_c1_t: 0.0,
            cur_max_c1: 0.0,
            cur_mean_c1: 0.0,
            eroded_total: 0.0,
            deposit_total: 0.0,
            n_outflow: 0.0,
            n_flocc: 0.0,
            n_dep: 0.0,
            law,
            e_t: temperature_factor(sc.snow.temperature_c, sc.snow.a_c),
            volume: sc.snow.volume,
            plug_tan: sc.friction.plug_tan(),
            h_min: sc.numerics.h_min_m,
            head_length: sc.erosion.head_length_m,
            u_min_erode: sc.erosion.u_min_m_s,
            u_min_dep: sc.deposition.u_min_m_s,
            relax: sc.deposition.relax_time_s,
        }
    }

    pub fn eroded_volume(&self, area: f64) -> f64 {
        self.eroded_total * area
    }
    pub fn deposit_volume(&self, area: f64) -> f64 {
        self.deposit_total * area
    }
    pub fn eroded_depth_field(&self, cos: &[f64]) -> Vec<f64> {
        if self.eroded_h.is_empty() {
            return vec![0.0; cos.len()];
        }
        self.eroded_h.iter().zip(cos).map(|(e, c)| e * c).collect()
    }
    /// c1 of the material in each cell (0 where none, or without snowballs).
    pub fn c1_field(&self, h: &[f64]) -> Vec<f64> {
        match (&self.law, self.n_on) {
            (Some(l), true) => h
                .iter()
                .zip(&self.na)
                .map(|(h, n)| {
                    if *h > 0.0 {
                        c1_of_nu(n / h, l.cs0(), l.d_ratio())
                    } else {
                        0.0
                    }
                })
                .collect(),
            _ => vec![0.0; h.len()],
        }
    }
    pub fn number_budget(
        &self,
        released: f64,
        secondary: f64,
        inflow: f64,
        area: f64,
    ) -> super::NumberBudget {
        if !self.n_on {
            return super::NumberBudget::default();
        }
        super::NumberBudget {
            released_m3: released,
            secondary_released_m3: secondary,
            inflow_m3: inflow,
            eroded_m3: self.eroded_total * area,
            flowing_m3: self.na.iter().sum::<f64>() * area,
            deposited_m3: self.n_dep * area,
            flocculated_m3: self.n_flocc * area,
            outflow_m3: self.n_outflow * area,
        }
    }
}

/// ΣK(c1) of a cell from its memo slots: the stored value when it is for this `c1` (bit for
/// bit the value `law.k_sum(c1)` would give), else computed and stored. c1 ≤ 0 (fresh snow)
/// comes from the law's own cache and leaves the slots alone.
#[inline]
pub(super) fn memo_k_sum(law: &GranularLaw, c1_slot: &mut f64, ks_slot: &mut f64, c1: f64) -> f64 {
    if c1 <= 0.0 {
        return law.k_sum_at(c1);
    }
    if c1.to_bits() != c1_slot.to_bits() {
        *ks_slot = law.k_sum(c1);
        *c1_slot = c1;
    }
    *ks_slot
}

/// ΣK for a cell at basal state `s` (its c1 set): from the cell's memo where the law reads ΣK
/// there (`GranularLaw::reads_k_sum`), else the fresh-snow ΣK, which gives the same bits there
/// without the two cube roots.
#[inline]
pub(super) fn k_sum_for(
    law: &GranularLaw,
    s: &BasalState,
    c1_slot: &mut f64,
    ks_slot: &mut f64,
) -> f64 {
    if law.reads_k_sum(s) {
        memo_k_sum(law, c1_slot, ks_slot, s.c1)
    } else {
        law.k_sum_at(0.0)
    }
}

/// The number density's share of a stage's update, row by row inside the update pass (the
/// mass fluxes of the row's faces are at hand there): N moves with the same face mass fluxes as
/// H, upwinded, so a uniform ν stays uniform and N stays ≥ 0 under the CFL limit.
pub(super) struct NumberRow<'b> {
    m: &'b Metric,
    nu: &'b [f64],
    ns: &'b [f64],
    nd: Sp<f64>,
    fy: &'b [Flux],
}

impl<'b> NumberRow<'b> {
    /// The stage's source N (`na` in stage 1, `nb` in stage 2).
    pub(super) fn source(&self) -> &'b [f64] {
        self.ns
    }

    /// Flux of N through a face with mass flux `mf` from cell `a` to `b`: ν of the upwind
    /// cell, of the inside cell at a boundary face (a DEM edge or NODATA: one side only is a
    /// cell).
    /// Without branches on the flux's sign (they are unpredictable along a row): the upwind
    /// cell's index is selected, `c` (the row's cell, always valid) standing in where the face
    /// has no cell to read (an outside face, whose mass flux is 0).
    #[inline(always)]
    fn flux(&self, mf: f64, kind: u8, a: usize, b: usize, c: usize) -> f64 {
        let from_a = kind == LEFT_INSIDE || (kind == INTERIOR && mf > 0.0);
        let up = if kind == OUTSIDE {
            c
        } else if from_a {
            a
        } else {
            b
        };
        let f = mf * self.nu[up];
        if mf == 0.0 { 0.0 } else { f }
    }

    /// Cells `lo..hi` of row j with the row's x-face fluxes `frow`: N_d = N_s + r·(flux
    /// differences), or in stage 2 its mean with N_d; returns what leaves the domain through
    /// the row's boundary faces (rate per metre of face).
    pub(super) fn row(
        &self,
        j: usize,
        lo: usize,
        hi: usize,
        frow: &[Flux],
        r: f64,
        stage2: bool,
    ) -> f64 {
        let m = self.m;
        let nx = m.nx;
        // SAFETY: row j is this task's (rows.rs contract).
        let nd = unsafe { self.nd.slice(j * nx, nx) };
        let open = |k: u8| k != INTERIOR && k != OUTSIDE;
        let f0 = j * (nx + 1);
        let mut out = 0.0;
        for i in lo..hi {
            let c = j * nx + i;
            if !m.valid[c] {
                continue;
            }
            let (fl, gl) = (f0 + i, c);
            let kx = (m.fx.kind[fl], m.fx.kind[fl + 1]);
            let ky = (m.fy.kind[gl], m.fy.kind[gl + nx]);
            // Flux of N through the four faces, positive along +x / +y.
            let fxl = self.flux(frow[i].m, kx.0, c.wrapping_sub(1), c, c);
            let fxr = self.flux(frow[i + 1].m, kx.1, c, c + 1, c);
            let fyl = self.flux(self.fy[gl].m, ky.0, c.wrapping_sub(nx), c, c);
            let fyr = self.flux(self.fy[gl + nx].m, ky.1, c, c + nx, c);
            // Boundary faces touch one valid cell each: book what leaves through them here.
            if open(kx.0) {
                out -= fxl;
            }
            if open(kx.1) {
                out += fxr;
            }
            if open(ky.0) {
                out -= fyl;
            }
            if open(ky.1) {
                out += fyr;
            }
            let n1 = self.ns[c] - r * (fxr - fxl + fyr - fyl);
            nd[i] = if stage2 { 0.5 * (nd[i] + n1) } else { n1 };
        }
        out
    }
}

impl SnowState {
    /// What the stage's update needs to move N along with H with the mass fluxes `fy` of the
    /// y-faces (the x-faces' come row by row): ν of the halo (`number_nu`), the source N, row
    /// access to the destination; `None` without snowballs.
    pub(super) fn number_row<'b>(
        &'b mut self,
        stage2: bool,
        m: &'b Metric,
        fy: &'b [Flux],
    ) -> Option<NumberRow<'b>> {
        if !self.n_on {
            return None;
        }
        let (ns, nd) = if stage2 {
            (&self.nb, &mut self.na)
        } else {
            (&self.na, &mut self.nb)
        };
        Some(NumberRow {
            m,
            nu: &self.nu,
            ns,
            nd: Sp::new(nd),
            fy,
        })
    }

    /// Books what left the domain in a stage of weight `w` (s) in the step: `rate` is the
    /// stage's sum over rows of `NumberRow::row` (per metre of face).
    pub(super) fn book_number_outflow(&mut self, w: f64, rate: f64, dx: f64) {
        self.n_outflow += w * rate * dx / (dx * dx);
    }

    /// Row access to the ΣK memo for the friction pass, with snowballs and the granular law.
    pub(super) fn memo_ptrs(&mut self) -> Option<(Sp<f64>, Sp<f64>)> {
        if self.memo_c1.is_empty() {
            return None;
        }
        Some((Sp::new(&mut self.memo_c1), Sp::new(&mut self.memo_ks)))
    }
}

impl Sim<'_> {
    /// ν = N/H of the stage's source (`a` in stage 1, `b` in stage 2) over the region's halo:
    /// every cell a face of the region touches, once per cell, before the stage's update moves
    /// N with its mass fluxes (`NumberRow`).
    pub(super) fn number_nu(&mut self, stage2: bool) {
        let nx = self.m.nx;
        let sn = &mut self.snow;
        let (hs, ns) = if stage2 {
            (&self.b.h, &sn.nb)
        } else {
            (&self.a.h, &sn.na)
        };
        let reg = &self.reg;
        let nu = Sp::new(&mut sn.nu);
        self.team.rows(reg.hj0, reg.hj1, &reg.cum, reg.cells, |j| {
            let (lo, hi) = (reg.hlo[j], reg.hhi[j]);
            if lo >= hi {
                return;
            }
            // SAFETY: row j is this task's (rows.rs contract).
            let nur = unsafe { nu.slice(j * nx, nx) };
            let (h, n) = (&hs[j * nx..(j + 1) * nx], &ns[j * nx..(j + 1) * nx]);
            for i in lo..hi {
                nur[i] = if h[i] > 0.0 { n[i] / h[i] } else { 0.0 };
            }
        });
    }

    /// Flocculation, erosion and deposition of every active cell over dt (after friction).
    pub(super) fn processes(&mut self, dt: f64) {
        let m = &self.m;
        let nx = m.nx;
        let sn = &mut self.snow;
        let a = &mut self.a;
        let t_after = self.t + dt;
        let mut cur_max: f64 = 0.0;
        let (mut c1h, mut hsum) = (0.0, 0.0);
        let reg = &self.reg;
        for j in reg.j0..reg.j1 {
            for i in reg.lo[j]..reg.hi[j] {
                let c = j * nx + i;
                let mut h = a.h[c];
                if h <= 0.0 || !m.valid[c] {
                    continue;
                }
                let cos = m.cos[c];
                let tan = m.tan[c];
                let (qx, qy) = (a.qx[c], a.qy[c]);
                let v2 = qx * qx + qy * qy;
                let speed = if h >= self.thr[c] && v2 > 0.0 {
                    v2.sqrt() * m.speed_ratio(c, qx, qy) / h
                } else {
                    0.0
                };
                // (1) Snowballs: ν decays at the depth-mean shear rate (zero in a plug).
                if sn.n_on
                    && let Some(law) = &sn.law
                {
                    let nu = sn.na[c] / h;
                    let c1 = c1_of_nu(nu, law.cs0(), law.d_ratio());
                    let mut state = BasalState {
                        h: h * cos,
                        speed,
                        cos_theta: cos,
                        tan_theta: tan,
                        c1,
                        k_sum: None,
                    };
                    state.k_sum = Some(k_sum_for(
                        law,
                        &state,
                        &mut sn.memo_c1[c],
                        &mut sn.memo_ks[c],
                    ));
                    let gamma = law.mean_shear_rate(&state);
                    if gamma > 0.0 {
                        let nu1 = flocculate(nu, gamma, sn.e_t, law.cs0(), dt, sn.volume);
                        sn.n_flocc += (nu - nu1) * h;
                        sn.na[c] = nu1 * h;
                    }
                }
                // (2) Erosion at a moving head; (3) deposition of a slow plug.
                let hn = h * cos;
                if sn.erode_on && sn.left[c] > 0.0 && hn > sn.h_min && speed > sn.u_min_erode {
                    let e = eroded_depth(sn.d_n[c], sn.left[c], speed, dt, sn.head_length);
                    let dh = e / cos;
                    sn.left[c] -= e;
                    sn.eroded_h[c] += dh;
                    sn.eroded_total += dh;
                    self.bed[c] -= dh;
                    if let Some(lb) = self.live.as_mut() {
                        lb.moved(c, self.bed[c]);
                    }
                    h += dh;
                    if sn.n_on {
                        sn.na[c] += dh;
                    }
                } else if sn.deposit_on && speed <= sn.u_min_dep && tan <= sn.plug_tan {
                    let mut keep = deposition_keep(dt, sn.relax);
                    if hn * keep < sn.h_min {
                        keep = 0.0;
                    }
                    let dh = h * (1.0 - keep);
                    sn.deposit_h[c] += dh;
                    sn.deposit_total += dh;
                    self.bed[c] += dh;
                    if let Some(lb) = self.live.as_mut() {
                        lb.moved(c, self.bed[c]);
                    }
                    h -= dh;
                    if keep == 0.0 {
                        h = 0.0;
                    }
                    a.qx[c] *= keep;
                    a.qy[c] *= keep;
                    if sn.n_on {
                        sn.n_dep += sn.na[c] * (1.0 - keep);
                        sn.na[c] *= keep;
                    }
                }
                a.h[c] = h;
                if sn.n_on
                    && h >= self.thr[c]
                    && let Some(law) = &sn.law
                {
                    let c1 = c1_of_nu(sn.na[c] / h, law.cs0(), law.d_ratio());
                    sn.peak_c1[c] = sn.peak_c1[c].max(c1);
                    cur_max = cur_max.max(c1);
                    if speed > 0.0 {
                        c1h += c1 * h;
                        hsum += h;
                    }
                }
            }
        }
        sn.cur_max_c1 = cur_max;
        sn.cur_mean_c1 = if hsum > 0.0 { c1h / hsum } else { 0.0 };
        if sn.cur_mean_c1 > sn.max_mean_c1 {
            sn.max_mean_c1 = sn.cur_mean_c1;
            sn.max_mean_c1_t = t_after;
        }
        if cur_max > sn.max_c1 {
            sn.max_c1 = cur_max;
            sn.max_c1_t = t_after;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::granular::GranularParams;

    #[test]
    fn the_k_sum_memo_gives_the_laws_value_bit_for_bit() {
        let law = GranularParams::default().law();
        let (mut c1_slot, mut ks_slot) = (f64::NAN, 0.0);
        // Repeats (a hit), changes (a miss), fresh snow (the law's cache, slots untouched)
        // and values a ulp apart (a miss: the memo is keyed on the bits).
        let x = 0.123_456_789f64;
        for c1 in [
            x,
            x,
            0.2,
            0.0,
            -0.0,
            0.2,
            f64::from_bits(x.to_bits() + 1),
            x,
            0.35,
        ] {
            let k = memo_k_sum(&law, &mut c1_slot, &mut ks_slot, c1);
            assert_eq!(k.to_bits(), law.k_sum(c1).to_bits(), "c1 = {c1:e}");
        }
        assert_eq!(c1_slot, 0.35);
    }
}
