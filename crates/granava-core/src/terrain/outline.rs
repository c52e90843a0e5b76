//! Outlines of a mask: the cell-boundary polygons of the cells a mask holds, as OGC simple
//! features that GEOS, GDAL and QGIS take as valid.
//!
//! The boundary is walked with the inside on the left, turning left where two cells meet only
//! at a corner, so cells that share only a corner are never joined (4-connectivity) and each
//! polygon's interior is connected. A walk can still pass one corner twice: where a part of the
//! outside reaches into a region through a corner. A valid ring may not, so each walk is cut at
//! its repeated corners into simple rings. Counter-clockwise rings are outer rings; clockwise
//! ones are holes, each given to the outer ring around a cell next to it. Rings then meet only
//! at single corners, which the OGC rules allow (a hole touching its outer ring at a point, two
//! polygons touching at a point).

use std::collections::HashMap;

use super::{GridGeom, Polygon};

/// Traces the cell-boundary outline of a mask into polygons (outer rings counter-clockwise,
/// holes clockwise, in map coordinates, vertices only at corners, every ring simple). Cells
/// that meet only at a corner belong to different polygons, so `rasterize(geom,
/// &trace_mask(..))` gives back the mask exactly.
pub fn trace_mask(geom: &GridGeom, mask: &[bool]) -> Vec<Polygon> {
    if mask.len() != geom.len() || geom.is_empty() {
        return Vec::new();
    }
    let corners = Corners {
        geom,
        nv: geom.ncols + 1,
    };
    let (edges, n_edges) = boundary_edges(&corners, mask);
    let mut used = vec![0u8; edges.len()];
    let mut rings = Vec::new();
    for v0 in 0..edges.len() {
        for d0 in 0..4u8 {
            if edges[v0] & (1 << d0) == 0 || used[v0] & (1 << d0) != 0 {
                continue;
            }
            let walk = walk_ring(&corners, &edges, &mut used, (v0, d0), n_edges);
            for ids in simple_rings(walk) {
                if ids.len() < 4 {
                    continue;
                }
                let pts: Vec<(f64, f64)> = ids.iter().map(|&v| corners.xy(v)).collect();
                rings.push(TracedRing {
                    area: signed_area(&pts),
                    inside: corners.left_cell(ids[0], corners.direction(ids[0], ids[1])),
                    pts,
                });
            }
        }
    }
    nest_holes(rings)
}

/// The corner lattice of a grid: vertex `v = j·(ncols + 1) + i` is the lower-left corner of
/// cell (i, j); direction `d` is 0 E, 1 N, 2 W, 3 S.
struct Corners<'a> {
    geom: &'a GridGeom,
    /// Vertices per row (ncols + 1).
    nv: usize,
}

impl Corners<'_> {
    fn id(&self, i: usize, j: usize) -> usize {
        j * self.nv + i
    }

    /// The vertex one step from `v` in direction `d`.
    fn step(&self, v: usize, d: u8) -> usize {
        match d {
            0 => v + 1,
            1 => v + self.nv,
            2 => v - 1,
            _ => v - self.nv,
        }
    }

    /// The direction from `a` to `b`, two distinct vertices on one grid line.
    fn direction(&self, a: usize, b: usize) -> u8 {
        let (ai, aj) = (a % self.nv, a / self.nv);
        let (bi, bj) = (b % self.nv, b / self.nv);
        match (bj.cmp(&aj), bi.cmp(&ai)) {
            (std::cmp::Ordering::Equal, std::cmp::Ordering::Greater) => 0,
            (std::cmp::Ordering::Greater, _) => 1,
            (std::cmp::Ordering::Equal, _) => 2,
            _ => 3,
        }
    }

    /// Map coordinates of vertex `v`.
    fn xy(&self, v: usize) -> (f64, f64) {
        let g = self.geom;
        (
            g.x_min + (v % self.nv) as f64 * g.cell,
            g.y_min + (v / self.nv) as f64 * g.cell,
        )
    }

    /// The centre of the cell on the left of edge (v, d).
    fn left_cell(&self, v: usize, d: u8) -> (f64, f64) {
        let g = self.geom;
        let (vi, vj) = ((v % self.nv) as f64, (v / self.nv) as f64);
        let (ci, cj) = match d {
            0 => (vi, vj),
            1 => (vi - 1.0, vj),
            2 => (vi - 1.0, vj - 1.0),
            _ => (vi, vj - 1.0),
        };
        (g.x_min + (ci + 0.5) * g.cell, g.y_min + (cj + 0.5) * g.cell)
    }
}

/// Outgoing boundary edges per vertex (bit d for direction d), each with the inside cell on its
/// left, and how many there are.
fn boundary_edges(corners: &Corners, mask: &[bool]) -> (Vec<u8>, usize) {
    let (nc, nr) = (corners.geom.ncols, corners.geom.nrows);
    let inside = |i: isize, j: isize| {
        i >= 0
            && j >= 0
            && (i as usize) < nc
            && (j as usize) < nr
            && mask[j as usize * nc + i as usize]
    };
    let mut edges = vec![0u8; corners.nv * (nr + 1)];
    let mut n_edges = 0usize;
    for j in 0..nr {
        for i in 0..nc {
            if !mask[j * nc + i] {
                continue;
            }
            let (ii, jj) = (i as isize, j as isize);
            for (nb, v, d) in [
                (inside(ii, jj - 1), corners.id(i, j), 0u8),
                (inside(ii + 1, jj), corners.id(i + 1, j), 1),
                (inside(ii, jj + 1), corners.id(i + 1, j + 1), 2),
                (inside(ii - 1, jj), corners.id(i, j + 1), 3),
            ] {
                if !nb {
                    edges[v] |= 1 << d;
                    n_edges += 1;
                }
            }
        }
    }
    (edges, n_edges)
}

/// Follows the boundary from edge `start` until it closes, marking the edges walked in `used`,
/// and returns the vertices where it turns, in order. At most `n_edges` + 1 steps, so a broken
/// boundary cannot loop for ever.
fn walk_ring(
    corners: &Corners,
    edges: &[u8],
    used: &mut [u8],
    start: (usize, u8),
    n_edges: usize,
) -> Vec<usize> {
    let mut turns = Vec::new();
    let (mut v, mut d) = start;
    for _ in 0..=n_edges {
        used[v] |= 1 << d;
        let w = corners.step(v, d);
        // Prefer the left turn at a corner shared by two diagonal cells: it keeps to the cell
        // the walk came along, so diagonal cells are not joined.
        let Some(nd) = [(d + 1) % 4, d, (d + 3) % 4]
            .into_iter()
            .find(|c| edges[w] & (1 << c) != 0)
        else {
            break;
        };
        if nd != d {
            turns.push(w);
        }
        (v, d) = (w, nd);
        if (v, d) == start {
            break;
        }
    }
    turns
}

/// A closed walk (its last vertex joins its first) cut into closed walks that visit no vertex
/// twice: each time the walk comes back to a vertex it has on its path, the loop since then is
/// one ring and the path goes on from that vertex.
fn simple_rings(walk: Vec<usize>) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let mut path: Vec<usize> = Vec::with_capacity(walk.len());
    let mut at: HashMap<usize, usize> = HashMap::new();
    for v in walk {
        if let Some(&k) = at.get(&v) {
            let ring: Vec<usize> = path.drain(k..).collect();
            for u in &ring {
                at.remove(u);
            }
            out.push(ring);
        }
        at.insert(v, path.len());
        path.push(v);
    }
    out.push(path);
    out
}

/// Signed area of a ring (shoelace): positive counter-clockwise.
fn signed_area(pts: &[(f64, f64)]) -> f64 {
    let n = pts.len();
    let a2: f64 = (0..n)
        .map(|k| {
            let ((x0, y0), (x1, y1)) = (pts[k], pts[(k + 1) % n]);
            x0 * y1 - x1 * y0
        })
        .sum();
    a2 / 2.0
}

/// A traced ring with its signed area and the centre of a mask cell next to it.
struct TracedRing {
    pts: Vec<(f64, f64)>,
    area: f64,
    inside: (f64, f64),
}

/// Polygons from traced rings: each counter-clockwise ring is an outer ring, each clockwise one
/// a hole of the smallest outer ring around the mask cell next to it (the outer ring of that
/// cell's region: regions inside the region's holes do not hold it).
fn nest_holes(rings: Vec<TracedRing>) -> Vec<Polygon> {
    let mut polys: Vec<Polygon> = Vec::new();
    let mut areas = Vec::new();
    let mut holes = Vec::new();
    for r in rings {
        if r.area > 0.0 {
            polys.push(Polygon { rings: vec![r.pts] });
            areas.push(r.area);
        } else {
            holes.push((r.pts, r.inside));
        }
    }
    let shells = polys.clone();
    for (h, (x, y)) in holes {
        let parent = (0..shells.len())
            .filter(|&k| shells[k].contains(x, y))
            .min_by(|&a, &b| areas[a].total_cmp(&areas[b]));
        if let Some(k) = parent {
            polys[k].rings.push(h);
        }
    }
    polys
}
