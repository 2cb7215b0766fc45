//! Tetrahedral meshes: the container, its validation, boundary surface and connectivity.

pub mod generate;
pub mod io;
pub mod refine;
mod topology;
pub mod transfer;
mod validate;

pub use topology::{boundary_faces, connected_components};
pub use validate::{ValidationOptions, ValidationReport, validate, validate_located};

use crate::error::{Error, Result};

/// A linear tetrahedral mesh. Tets are positively oriented after validation:
/// det[b − a, c − a, d − a] > 0.
#[derive(Debug, Clone, PartialEq)]
pub struct TetMesh {
    pub vertices: Vec<[f64; 3]>,
    pub tets: Vec<[u32; 4]>,
}

impl TetMesh {
    /// Builds a mesh, checking only that indices are in range (full checks: [`validate`]).
    pub fn new(vertices: Vec<[f64; 3]>, tets: Vec<[u32; 4]>) -> Result<Self> {
        let n = vertices.len();
        if let Some((t, tet)) = tets
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&v| v as usize >= n))
        {
            return Err(Error::mesh(format!(
                "tet {t} has vertex index out of range: {tet:?} with {n} vertices"
            )));
        }
        Ok(TetMesh { vertices, tets })
    }

    pub fn num_vertices(&self) -> usize {
        self.vertices.len()
    }
    pub fn num_tets(&self) -> usize {
        self.tets.len()
    }

    /// The corner positions of tet `t`.
    #[inline]
    pub fn tet_corners(&self, t: usize) -> [[f64; 3]; 4] {
        self.tets[t].map(|v| self.vertices[v as usize])
    }

    /// Signed volume of tet `t` (positive when oriented as documented on [`TetMesh`]).
    #[inline]
    pub fn signed_volume(&self, t: usize) -> f64 {
        signed_volume(&self.tet_corners(t))
    }

    pub fn total_volume(&self) -> f64 {
        (0..self.tets.len()).map(|t| self.signed_volume(t)).sum()
    }

    /// Axis-aligned bounding box (min, max). An empty mesh gives zeros.
    pub fn bounding_box(&self) -> ([f64; 3], [f64; 3]) {
        if self.vertices.is_empty() {
            return ([0.0; 3], [0.0; 3]);
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &self.vertices {
            for d in 0..3 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        (lo, hi)
    }

    /// Length of the bounding-box diagonal: the mesh's length scale.
    pub fn diameter(&self) -> f64 {
        let (lo, hi) = self.bounding_box();
        ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt()
    }

    /// The mesh of the tets where `keep` is true, without the vertices no kept tet uses
    /// (vertex order preserved). Carves holes and cuts into a shape.
    pub fn retain_tets(&self, keep: &[bool]) -> TetMesh {
        let mut new_index = vec![u32::MAX; self.vertices.len()];
        let mut used = vec![false; self.vertices.len()];
        for (t, tet) in self.tets.iter().enumerate() {
            if keep[t] {
                tet.iter().for_each(|&v| used[v as usize] = true);
            }
        }
        let mut vertices = Vec::new();
        for (v, &u) in used.iter().enumerate() {
            if u {
                new_index[v] = vertices.len() as u32;
                vertices.push(self.vertices[v]);
            }
        }
        let tets = self
            .tets
            .iter()
            .zip(keep)
            .filter(|(_, k)| **k)
            .map(|(tet, _)| tet.map(|v| new_index[v as usize]))
            .collect();
        TetMesh { vertices, tets }
    }

    /// The centroid of tet `t` (the mean of its corners).
    pub fn tet_centroid(&self, t: usize) -> [f64; 3] {
        let c = self.tet_corners(t);
        [0, 1, 2].map(|d| (c[0][d] + c[1][d] + c[2][d] + c[3][d]) / 4.0)
    }

    /// Applies `f` to every rest position (used to scale, rotate or translate a mesh).
    pub fn map_vertices(&mut self, mut f: impl FnMut([f64; 3]) -> [f64; 3]) {
        for p in &mut self.vertices {
            *p = f(*p);
        }
    }
}

/// det[b − a, c − a, d − a] / 6.
#[inline]
pub fn signed_volume(p: &[[f64; 3]; 4]) -> f64 {
    let e = |i: usize| [p[i][0] - p[0][0], p[i][1] - p[0][1], p[i][2] - p[0][2]];
    let (a, b, c) = (e(1), e(2), e(3));
    (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
        + a[2] * (b[0] * c[1] - b[1] * c[0]))
        / 6.0
}
