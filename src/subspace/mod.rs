//! Linear subspaces u = B z of the displacement field, built from eigenmodes, skinning
//! eigenmodes or snapshots. Every integrator consumes them through [`Subspace`].

pub mod cache;
pub mod modes;
pub mod pod;

pub use modes::{ModeKind, ModeOptions, Modes, RigOrthogonality, compute_modes};

use faer::Mat;

/// A linear displacement subspace of dimension `dim()` over `num_vertices()` vertices.
pub trait Subspace: Send + Sync {
    fn dim(&self) -> usize;
    fn num_vertices(&self) -> usize;
    /// u = B z (flat 3n).
    fn apply(&self, z: &[f64]) -> Vec<f64>;
    /// Bᵀ f for a flat 3n vector f.
    fn apply_transpose(&self, f: &[f64]) -> Vec<f64>;
    /// The dense 3n × dim matrix (materialized on request only: tests and small problems).
    fn to_dense(&self) -> Mat<f64> {
        let (n3, k) = (3 * self.num_vertices(), self.dim());
        let mut b = Mat::<f64>::zeros(n3, k);
        let mut e = vec![0.0; k];
        for j in 0..k {
            e[j] = 1.0;
            let col = self.apply(&e);
            for i in 0..n3 {
                b[(i, j)] = col[i];
            }
            e[j] = 0.0;
        }
        b
    }
}

/// An explicit basis: columns are 3n displacement fields (displacement modes, POD).
#[derive(Debug, Clone)]
pub struct DenseBasis {
    pub columns: Mat<f64>,
}

impl Subspace for DenseBasis {
    fn dim(&self) -> usize {
        self.columns.ncols()
    }
    fn num_vertices(&self) -> usize {
        self.columns.nrows() / 3
    }
    fn apply(&self, z: &[f64]) -> Vec<f64> {
        let b = &self.columns;
        (0..b.nrows())
            .map(|i| (0..b.ncols()).map(|j| b[(i, j)] * z[j]).sum())
            .collect()
    }
    fn apply_transpose(&self, f: &[f64]) -> Vec<f64> {
        let b = &self.columns;
        (0..b.ncols())
            .map(|j| (0..b.nrows()).map(|i| b[(i, j)] * f[i]).sum())
            .collect()
    }
    fn to_dense(&self) -> Mat<f64> {
        self.columns.clone()
    }
}

/// Skinning-eigenmode subspace: per-vertex weights W (n × m) lifted by linear blend skinning,
/// u_i = Σ_j w_ij T_j [X_i; 1] with T_j a 3×4 affine matrix: 12 DOFs per mode. Stores only W
/// and the rest positions; z holds the T_j column-major (12 numbers per mode).
#[derive(Debug, Clone)]
pub struct SkinningBasis {
    pub rest: Vec<[f64; 3]>,
    pub weights: Mat<f64>,
}

impl SkinningBasis {
    fn homogeneous(&self, i: usize) -> [f64; 4] {
        let p = self.rest[i];
        [p[0], p[1], p[2], 1.0]
    }
}

impl Subspace for SkinningBasis {
    fn dim(&self) -> usize {
        12 * self.weights.ncols()
    }
    fn num_vertices(&self) -> usize {
        self.rest.len()
    }
    fn apply(&self, z: &[f64]) -> Vec<f64> {
        let m = self.weights.ncols();
        let mut u = vec![0.0; 3 * self.rest.len()];
        for i in 0..self.rest.len() {
            let xh = self.homogeneous(i);
            for j in 0..m {
                let w = self.weights[(i, j)];
                // T_j is 3×4 column-major: T[r][c] = z[12 j + 3 c + r].
                for c in 0..4 {
                    for r in 0..3 {
                        u[3 * i + r] += w * z[12 * j + 3 * c + r] * xh[c];
                    }
                }
            }
        }
        u
    }
    fn apply_transpose(&self, f: &[f64]) -> Vec<f64> {
        let m = self.weights.ncols();
        let mut out = vec![0.0; 12 * m];
        for i in 0..self.rest.len() {
            let xh = self.homogeneous(i);
            for j in 0..m {
                let w = self.weights[(i, j)];
                for c in 0..4 {
                    for r in 0..3 {
                        out[12 * j + 3 * c + r] += w * xh[c] * f[3 * i + r];
                    }
                }
            }
        }
        out
    }
}
