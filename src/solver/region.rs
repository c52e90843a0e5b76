//! The active region: per row the interval of cells where work is done, its halo for the
//! limited slopes, the y-face rows between, and the still-cell marks of the static-face rule.

use super::Sim;
use super::kernel::Bbox;

/// Where work is done: per row an interval of cells [lo, hi) (empty where lo ≥ hi), the wet
/// cells dilated by `MARGIN` in both directions (mass moves at most one cell per stage, the
/// stencils read two more), plus the inflow cells while the inflow lasts.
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
}

const MARGIN: usize = 3;

impl Region {
    pub(super) fn empty(nx: usize, ny: usize) -> Self {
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
        }
    }

    /// Rebuilds from the wet extent of each row (`wet[j]`: inclusive columns) and an extra box.
    pub(super) fn rebuild(
        &mut self,
        nx: usize,
        ny: usize,
        wet: impl Iterator<Item = (usize, usize, usize)>,
        extra: Option<Bbox>,
    ) {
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
        for (j, i0, i1) in wet {
            add(
                self,
                j.saturating_sub(MARGIN),
                (j + 1 + MARGIN).min(ny),
                i0.saturating_sub(MARGIN),
                (i1 + 1 + MARGIN).min(nx),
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
        self.cells = (j0..j1)
            .map(|j| self.hi[j].saturating_sub(self.lo[j]))
            .sum();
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
    /// The region of the initial state: wet rows only, dilated, plus the inflow.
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
        let mut reg = std::mem::replace(&mut self.reg, Region::empty(0, 0));
        reg.rebuild(nx, ny, wet.into_iter(), extra);
        self.reg = reg;
    }

    /// The region of the next step, from the wet extent of each row of the last statistics pass.
    pub(super) fn next_region(&mut self) {
        let (j0, j1) = (self.reg.j0, self.reg.j1);
        let extra = self.inflow_extra();
        let (nx, ny) = (self.m.nx, self.m.ny);
        let srow = &self.srow;
        let wet = (j0..j1).filter_map(|j| srow[j].wet.map(|(a, b)| (j, a, b)));
        self.reg.rebuild(nx, ny, wet, extra);
    }

    /// The inflow cells with the margin, while the inflow lasts.
    fn inflow_extra(&self) -> Option<Bbox> {
        let (nx, ny) = (self.m.nx, self.m.ny);
        match (self.inflow_box, self.sc.inflow.as_ref()) {
            (Some(ib), Some(inf)) if self.t < inf.duration_s => Some(Bbox {
                i0: ib.i0.saturating_sub(MARGIN),
                i1: (ib.i1 + MARGIN).min(nx),
                j0: ib.j0.saturating_sub(MARGIN),
                j1: (ib.j1 + MARGIN).min(ny),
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
