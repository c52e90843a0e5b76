//! The active region: per row the interval of cells where work is done, its halo for the
//! limited slopes, the y-face rows between, the wet extent the statistics sum over, and the
//! still-cell marks of the static-face rule.
//!
//! The region follows the *live* cells, not every wet one: a cell is live when its material
//! flows (H ≥ the flow threshold) or still has momentum. A wet cell that is neither (a thin
//! layer at rest) cannot change by itself: its primitive depth is zero, so every face it shares
//! with another such cell or a dry one carries nothing, it gets no well-balancing source and no
//! friction, and the processes have already acted on it in the step it stopped (deposition
//! takes such a layer at once; erosion and flocculation need speed). It changes only when flow
//! comes within reach, and then the margin around the live cells covers it again. Outside the
//! region such cells still count in the volumes and depths of the statistics (`stats_row` visits
//! the row's wet extent), so the results are those of a region around every wet cell, bit for
//! bit, at a fraction of the cost (a third fewer active cells on avaKot).

use super::Sim;
use super::kernel::Bbox;

/// Where work is done: per row an interval of cells [lo, hi) (empty where lo ≥ hi), the live
/// cells dilated by `margin` cells in both directions (one per stage of the time step: mass
/// moves at most one cell per stage, so it cannot leave the region within the step), plus the inflow cells while the inflow lasts; and per row the wet
/// extent [wlo, whi) that the statistics visit, over rows sj0..sj1 (all rows with work or
/// material).
#[derive(Clone)]
pub(super) struct Region {
    pub(super) j0: usize,
    pub(super) j1: usize,
    pub(super) lo: Vec<usize>,
    pub(super) hi: Vec<usize>,
    pub(super) cells: usize,
    /// Cells whose limited slopes the faces read: the region dilated by one cell.
    pub(super) hj0: usize,
    pub(super) hj1: usize,
    pub(super) hlo: Vec<usize>,
    pub(super) hhi: Vec<usize>,
    /// y-face rows j0..=j1 (face row j between cell rows j−1 and j): faces `ylo..yhi`.
    pub(super) ylo: Vec<usize>,
    pub(super) yhi: Vec<usize>,
    /// Per row the columns [wlo, whi) that hold material (wet cells), live or not.
    pub(super) wlo: Vec<usize>,
    pub(super) whi: Vec<usize>,
    /// Rows the statistics visit: those of the region and those with wet cells.
    pub(super) sj0: usize,
    pub(super) sj1: usize,
    /// Cells around the live ones: the stages of a time step (1 or 2).
    margin: usize,
    /// Active cells in the rows before row j (`ny + 2` entries: the y-face rows run to
    /// `ny + 1`): how `Team::rows` splits the work of a pass.
    pub(super) cum: Vec<usize>,
}

impl Region {
    /// No region yet on an `nx` × `ny` grid, for a scheme of `stages` stages per step.
    pub(super) fn empty(nx: usize, ny: usize, stages: usize) -> Self {
        Self {
            j0: 0,
            j1: 0,
            lo: vec![nx; ny],
            hi: vec![0; ny],
            cells: 0,
            hj0: 0,
            hj1: 0,
            hlo: vec![nx; ny],
            hhi: vec![0; ny],
            ylo: vec![nx; ny + 1],
            yhi: vec![0; ny + 1],
            wlo: vec![nx; ny],
            whi: vec![0; ny],
            sj0: 0,
            sj1: 0,
            margin: stages,
            cum: vec![0; ny + 2],
        }
    }

    /// Rebuilds from the live and the wet extent of each row (`(j, first, last)`, inclusive
    /// columns) and an extra box.
    pub(super) fn rebuild(
        &mut self,
        nx: usize,
        ny: usize,
        live: impl Iterator<Item = (usize, usize, usize)>,
        wet: impl Iterator<Item = (usize, usize, usize)>,
        extra: Option<Bbox>,
    ) {
        for j in self.sj0..self.sj1 {
            self.wlo[j] = nx;
            self.whi[j] = 0;
        }
        let (mut wj0, mut wj1) = (ny, 0);
        for (j, i0, i1) in wet {
            self.wlo[j] = i0;
            self.whi[j] = i1 + 1;
            wj0 = wj0.min(j);
            wj1 = wj1.max(j + 1);
        }
        self.lo.iter_mut().for_each(|v| *v = nx);
        self.hi.iter_mut().for_each(|v| *v = 0);
        let (mut j0, mut j1) = (ny, 0);
        let mut add = |s: &mut Self, ja: usize, jb: usize, a: usize, b: usize| {
            for j in ja..jb {
                s.lo[j] = s.lo[j].min(a);
                s.hi[j] = s.hi[j].max(b);
            }
            if ja < jb {
                j0 = j0.min(ja);
                j1 = j1.max(jb);
            }
        };
        let mg = self.margin;
        for (j, i0, i1) in live {
            add(
                self,
                j.saturating_sub(mg),
                (j + 1 + mg).min(ny),
                i0.saturating_sub(mg),
                (i1 + 1 + mg).min(nx),
            );
        }
        if let Some(b) = extra
            && !b.is_empty()
        {
            add(self, b.j0, b.j1, b.i0, b.i1);
        }
        if j0 >= j1 {
            (j0, j1) = (0, 0);
        }
        self.j0 = j0;
        self.j1 = j1;
        (self.sj0, self.sj1) = match (j0 < j1, wj0 < wj1) {
            (true, true) => (j0.min(wj0), j1.max(wj1)),
            (true, false) => (j0, j1),
            (false, true) => (wj0, wj1),
            (false, false) => (0, 0),
        };
        let mut acc = 0;
        for j in 0..ny {
            self.cum[j] = acc;
            acc += self.hi[j].saturating_sub(self.lo[j]);
        }
        self.cum[ny] = acc;
        self.cum[ny + 1] = acc;
        self.cells = acc;
        // Halo for the slopes.
        self.hlo.iter_mut().for_each(|v| *v = nx);
        self.hhi.iter_mut().for_each(|v| *v = 0);
        if j0 < j1 {
            self.hj0 = j0.saturating_sub(1);
            self.hj1 = (j1 + 1).min(ny);
            for j in self.hj0..self.hj1 {
                let (mut a, mut b) = (nx, 0);
                for jj in j.saturating_sub(1)..(j + 2).min(ny) {
                    if self.lo[jj] < self.hi[jj] {
                        a = a.min(self.lo[jj]);
                        b = b.max(self.hi[jj]);
                    }
                }
                if a < b {
                    self.hlo[j] = a.saturating_sub(1);
                    self.hhi[j] = (b + 1).min(nx);
                }
            }
        } else {
            self.hj0 = 0;
            self.hj1 = 0;
        }
        self.ylo.iter_mut().for_each(|v| *v = nx);
        self.yhi.iter_mut().for_each(|v| *v = 0);
        for fj in j0..(j1 + 1).min(ny + 1).max(j0) {
            let (mut a, mut b) = (nx, 0);
            for jj in [fj.wrapping_sub(1), fj] {
                if jj < ny && self.lo[jj] < self.hi[jj] {
                    a = a.min(self.lo[jj]);
                    b = b.max(self.hi[jj]);
                }
            }
            self.ylo[fj] = a;
            self.yhi[fj] = b;
        }
    }
}

impl Sim<'_> {
    /// The region of the initial state: around every wet cell (a superset of the live ones),
    /// plus the inflow.
    pub(super) fn initial_region(&mut self) {
        let (nx, ny) = (self.m.nx, self.m.ny);
        let mut wet = Vec::new();
        for j in 0..ny {
            let row = &self.a.h[j * nx..(j + 1) * nx];
            let first = row.iter().position(|h| *h > 0.0);
            let last = row.iter().rposition(|h| *h > 0.0);
            if let (Some(i0), Some(i1)) = (first, last) {
                wet.push((j, i0, i1));
            }
        }
        let extra = self.inflow_extra();
        let mut reg = std::mem::replace(&mut self.reg, Region::empty(0, 0, 0));
        reg.rebuild(nx, ny, wet.iter().copied(), wet.iter().copied(), extra);
        self.reg = reg;
    }

    /// The region of the next step, from the live and wet extents of each row of the last
    /// statistics pass.
    pub(super) fn next_region(&mut self) {
        let (j0, j1) = (self.reg.sj0, self.reg.sj1);
        let extra = self.inflow_extra();
        let (nx, ny) = (self.m.nx, self.m.ny);
        let srow = &self.srow;
        let live = (j0..j1).filter_map(|j| srow[j].live.map(|(a, b)| (j, a, b)));
        let wet = (j0..j1).filter_map(|j| srow[j].wet.map(|(a, b)| (j, a, b)));
        self.reg.rebuild(nx, ny, live, wet, extra);
    }

    /// The inflow cells with the margin, while the inflow lasts.
    fn inflow_extra(&self) -> Option<Bbox> {
        let (nx, ny) = (self.m.nx, self.m.ny);
        match (self.inflow_box, self.sc.inflow.as_ref()) {
            (Some(ib), Some(inf)) if self.t < inf.duration_s => Some(Bbox {
                i0: ib.i0.saturating_sub(self.reg.margin),
                i1: (ib.i1 + self.reg.margin).min(nx),
                j0: ib.j0.saturating_sub(self.reg.margin),
                j1: (ib.j1 + self.reg.margin).min(ny),
            }),
            _ => None,
        }
    }

    /// Cells without momentum at the start of the step, over the cells the faces read (the
    /// region dilated by one): the static-face rule of `kernel::face_flux` asks for both stages.
    pub(super) fn mark_still(&mut self) {
        let nx = self.m.nx;
        let reg = &self.reg;
        for j in reg.hj0..reg.hj1 {
            // A halo row between two parts of the region may have no cells (lo = nx, hi = 0).
            if reg.hlo[j] >= reg.hhi[j] {
                continue;
            }
            let r = j * nx + reg.hlo[j]..j * nx + reg.hhi[j];
            for ((st, qx), qy) in self.still[r.clone()]
                .iter_mut()
                .zip(&self.a.qx[r.clone()])
                .zip(&self.a.qy[r])
            {
                *st = *qx == 0.0 && *qy == 0.0;
            }
        }
    }
}
