//! Carrying a per-vertex field from one tet mesh to other points by barycentric (piecewise
//! linear) interpolation: how a mesh-bound basis such as POD reaches another discretization of
//! the same shape (the baseline a neural field must beat there), and how a simulation's
//! positions reach a high-resolution render surface (fast_cody does this in a shader). Points outside every tet (a
//! remesh's boundary rarely matches exactly) take the tet whose barycentric coordinates are the
//! least negative, with those coordinates clamped and renormalized.

use crate::error::{Error, Result};
use crate::mesh::TetMesh;
use faer::Mat;
use rayon::prelude::*;
use rstar::{AABB, PointDistance, RTree, RTreeObject};

type Candidate = Option<(f64, usize, [f64; 4])>;

struct TetBox {
    tet: usize,
    bounds: AABB<[f64; 3]>,
}

impl RTreeObject for TetBox {
    type Envelope = AABB<[f64; 3]>;
    fn envelope(&self) -> Self::Envelope {
        self.bounds
    }
}

impl PointDistance for TetBox {
    fn distance_2(&self, point: &[f64; 3]) -> f64 {
        self.bounds.distance_2(point)
    }
}

/// A source tet's four vertices and a target point's weights on them.
pub type Stencil = ([u32; 4], [f64; 4]);

/// For each target point, its stencil in the source mesh.
pub struct BarycentricMap {
    pub entries: Vec<Stencil>,
    /// Points that lay outside the source mesh (beyond round-off).
    pub outside: usize,
}

/// Barycentric coordinates of x in the tet (None when degenerate).
fn barycentric(c: &[[f64; 3]; 4], x: [f64; 3]) -> Option<[f64; 4]> {
    let m = nalgebra::Matrix3::from_fn(|r, j| c[j + 1][r] - c[0][r]);
    let inv = m.try_inverse()?;
    let l = inv * nalgebra::Vector3::new(x[0] - c[0][0], x[1] - c[0][1], x[2] - c[0][2]);
    Some([1.0 - l.sum(), l[0], l[1], l[2]])
}

impl BarycentricMap {
    pub fn new(from: &TetMesh, points: &[[f64; 3]]) -> Result<Self> {
        if from.num_tets() == 0 {
            return Err(Error::param("transfer", "the source mesh has no tets"));
        }
        let boxes: Vec<TetBox> = (0..from.num_tets())
            .map(|t| {
                let c = from.tet_corners(t);
                let lo = [0, 1, 2].map(|d| c.iter().map(|p| p[d]).fold(f64::INFINITY, f64::min));
                let hi =
                    [0, 1, 2].map(|d| c.iter().map(|p| p[d]).fold(f64::NEG_INFINITY, f64::max));
                TetBox {
                    tet: t,
                    bounds: AABB::from_corners(lo, hi),
                }
            })
            .collect();
        let tree = RTree::bulk_load(boxes);
        let tol = 1e-9 * from.diameter();
        let located: Vec<(Stencil, bool)> = points
            .par_iter()
            .map(|&x| {
                let probe = AABB::from_corners(x.map(|v| v - tol), x.map(|v| v + tol));
                let mut best: Candidate = None;
                let consider = |best: &mut Candidate, t: usize| {
                    if let Some(l) = barycentric(&from.tet_corners(t), x) {
                        let worst = l.iter().copied().fold(f64::INFINITY, f64::min);
                        if best.is_none_or(|b| worst > b.0) {
                            *best = Some((worst, t, l));
                        }
                    }
                };
                for b in tree.locate_in_envelope_intersecting(&probe) {
                    consider(&mut best, b.tet);
                }
                let inside = best.is_some_and(|b| b.0 >= -1e-9);
                if !inside {
                    // Outside: search the tets near the closest box.
                    for b in tree.nearest_neighbor_iter(&x).take(32) {
                        consider(&mut best, b.tet);
                    }
                }
                let (_, t, l) = best.expect("the source mesh has non-degenerate tets");
                let clamped = l.map(|v| v.max(0.0));
                let s: f64 = clamped.iter().sum();
                ((from.tets[t], clamped.map(|v| v / s)), !inside)
            })
            .collect();
        let outside = located.iter().filter(|(_, o)| *o).count();
        Ok(BarycentricMap {
            entries: located.into_iter().map(|(e, _)| e).collect(),
            outside,
        })
    }

    /// The target points' positions for source positions `x` (flat 3n_from): each point moves
    /// with its embedding tet.
    pub fn map_positions(&self, x: &[f64]) -> Vec<[f64; 3]> {
        self.entries
            .par_iter()
            .map(|(vs, ws)| {
                std::array::from_fn(|d| (0..4).map(|a| ws[a] * x[3 * vs[a] as usize + d]).sum())
            })
            .collect()
    }

    /// Interpolates the columns of a 3n_from × k matrix of per-vertex vectors.
    pub fn apply(&self, columns: &Mat<f64>) -> Mat<f64> {
        let k = columns.ncols();
        Mat::from_fn(3 * self.entries.len(), k, |r, j| {
            let (vs, ws) = &self.entries[r / 3];
            (0..4)
                .map(|a| ws[a] * columns[(3 * vs[a] as usize + r % 3, j)])
                .sum()
        })
    }
}
