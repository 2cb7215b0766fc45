//! A subspace held at pinned vertices by linear constraints instead of by its construction:
//! B N with N an orthonormal basis of null(B_P), B_P the rows of B at the pinned vertices. For
//! skinning eigenmodes of the *free* body (the constant weight among them) this keeps the
//! affine transforms that fix the pins, so a stiff part attached to a single pin can turn about
//! it; modes built with the pin (weights vanishing there) hold a stiff part near the pin still,
//! since its weights are nearly constant and so nearly zero. Suited to a few pinned vertices:
//! each removes three directions.

use super::Subspace;
use crate::error::{Error, Result};
use faer::Mat;
use std::sync::Arc;

/// Singular values of B_P below this fraction of the largest count as zero (the directions
/// that move no pin), below the 1e-12 at which the integrators reject a basis moving its pins.
const RANK_TOL: f64 = 1e-13;

pub struct ConstrainedBasis {
    inner: Arc<dyn Subspace>,
    /// k × (k − rank B_P), orthonormal.
    null: Mat<f64>,
}

impl ConstrainedBasis {
    pub fn new(inner: Arc<dyn Subspace>, pinned: &[bool]) -> Result<Self> {
        let (n, k) = (inner.num_vertices(), inner.dim());
        if pinned.len() != n {
            return Err(Error::param("pin", "one flag per vertex"));
        }
        let pins: Vec<usize> = (0..n).filter(|&v| pinned[v]).collect();
        let mut c = Mat::<f64>::zeros(3 * pins.len(), k);
        let mut rows = vec![0.0; 3 * k];
        for (p, &v) in pins.iter().enumerate() {
            inner.vertex_rows(v, &mut rows);
            for d in 0..3 {
                for j in 0..k {
                    c[(3 * p + d, j)] = rows[d * k + j];
                }
            }
        }
        // null(C): the right singular vectors of C beyond its rank (an SVD of C itself, not
        // an eigendecomposition of CᵀC, which would square the roundoff of the null directions).
        let svd = c
            .svd()
            .map_err(|_| Error::Solver("pin constraints: SVD failed".into()))?;
        let sigma: Vec<f64> = (0..c.nrows().min(k)).map(|i| svd.S()[i]).collect();
        let top = sigma.iter().copied().fold(0.0f64, f64::max);
        let free: Vec<usize> = (0..k)
            .filter(|&j| sigma.get(j).is_none_or(|&s| s <= RANK_TOL * top))
            .collect();
        if free.is_empty() {
            return Err(Error::param(
                "subspace.pins",
                format!(
                    "{} pinned vertices leave no direction of the {k}-dimensional subspace free; \
                     build the pins into the modes (pins = \"basis\")",
                    pins.len()
                ),
            ));
        }
        let v = svd.V();
        let null = Mat::from_fn(k, free.len(), |i, j| v[(i, free[j])]);
        Ok(ConstrainedBasis { inner, null })
    }
}

impl ConstrainedBasis {
    /// The inner coordinates N q.
    fn lift(&self, q: &[f64]) -> Vec<f64> {
        (0..self.null.nrows())
            .map(|l| (0..q.len()).map(|j| self.null[(l, j)] * q[j]).sum())
            .collect()
    }
}

impl Subspace for ConstrainedBasis {
    fn dim(&self) -> usize {
        self.null.ncols()
    }

    fn num_vertices(&self) -> usize {
        self.inner.num_vertices()
    }

    /// u = B (N q): the inner basis's own (structured) product, after a k × q one.
    fn apply_into(&self, q: &[f64], u: &mut [f64]) {
        self.inner.apply_into(&self.lift(q), u);
    }

    fn apply_transpose(&self, f: &[f64]) -> Vec<f64> {
        let inner = self.inner.apply_transpose(f);
        (0..self.null.ncols())
            .map(|j| (0..inner.len()).map(|l| self.null[(l, j)] * inner[l]).sum())
            .collect()
    }

    fn project_vertex_operator(
        &self,
        l: faer::sparse::SparseColMatRef<'_, usize, f64>,
    ) -> Mat<f64> {
        let inner = self.inner.project_vertex_operator(l);
        self.null.transpose() * &inner * &self.null
    }

    fn vertex_rows(&self, i: usize, out: &mut [f64]) {
        let (k, q) = (self.null.nrows(), self.null.ncols());
        let mut rows = vec![0.0; 3 * k];
        self.inner.vertex_rows(i, &mut rows);
        for d in 0..3 {
            for j in 0..q {
                out[d * q + j] = (0..k).map(|l| rows[d * k + l] * self.null[(l, j)]).sum();
            }
        }
    }
}
