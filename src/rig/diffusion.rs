//! Scalar fields on a tet mesh diffused from fixed vertices into the rest: rig weights given on
//! the surface carried into the interior, and the momentum-leak weight D of complementary
//! dynamics. One implicit heat step with Dirichlet data, (M + τ L) w = 0 on the free vertices
//! (L the cotangent Laplacian, M the lumped mass); τ = ∞ is harmonic interpolation.

use crate::error::{Error, Result};
use crate::fem::operators::arap_laplacian;
use crate::fem::{ElementGeometry, mass};
use crate::linalg::SparseCholesky;
use crate::mesh::{TetMesh, boundary_faces};
use faer::Mat;
use faer::sparse::{SparseColMat, Triplet};
use std::sync::Arc;

/// The operators of every diffusion on one mesh, assembled once: the cotangent Laplacian
/// Σ_t V_t g_a·g_b (the ARAP Laplacian at μ = ½) and the lumped unit-density mass.
pub struct Diffusion {
    laplacian: SparseColMat<usize, f64>,
    mass: Vec<f64>,
}

impl Diffusion {
    pub fn new(mesh: &TetMesh) -> Result<Self> {
        let geom = Arc::new(ElementGeometry::new(mesh)?);
        Ok(Diffusion {
            laplacian: arap_laplacian(mesh, &geom, &vec![0.5; mesh.num_tets()]),
            mass: mass::lumped_vertex_masses(mesh, &geom, &vec![1.0; mesh.num_tets()]),
        })
    }

    /// Columns of `values` (n × c; only the rows of `fixed` vertices are read) extended to every
    /// vertex by one heat step of length `tau` (None: harmonic). Each connected piece of the
    /// mesh needs a fixed vertex.
    pub fn diffuse(&self, fixed: &[bool], values: &Mat<f64>, tau: Option<f64>) -> Result<Mat<f64>> {
        let (lap, lumped) = (&self.laplacian, &self.mass);
        let n = lumped.len();
        if fixed.len() != n || values.nrows() != n {
            return Err(Error::param(
                "diffusion",
                "one value row and flag per vertex",
            ));
        }
        if !fixed.iter().any(|&f| f) {
            return Err(Error::param("diffusion", "no vertex is fixed"));
        }
        if let Some(t) = tau
            && !(t.is_finite() && t > 0.0)
        {
            return Err(Error::param(
                "diffusion",
                format!("time must be positive, got {t}"),
            ));
        }
        let (scale_l, scale_m) = match tau {
            Some(t) => (t, 1.0),
            None => (1.0, 0.0),
        };
        // Free-vertex numbering.
        let mut index = vec![usize::MAX; n];
        let mut free = Vec::new();
        for v in 0..n {
            if !fixed[v] {
                index[v] = free.len();
                free.push(v);
            }
        }
        let mut out = values.clone();
        if free.is_empty() {
            return Ok(out);
        }
        let c = values.ncols();
        let mut trip = Vec::new();
        let mut rhs = Mat::<f64>::zeros(free.len(), c);
        let lr = lap.as_ref();
        for col in 0..n {
            for (row, &val) in lr.row_idx_of_col(col).zip(lr.val_of_col(col)) {
                let q = scale_l * val
                    + if row == col {
                        scale_m * lumped[col]
                    } else {
                        0.0
                    };
                match (index[row] != usize::MAX, index[col] != usize::MAX) {
                    (true, true) => trip.push(Triplet::new(index[row], index[col], q)),
                    // Known values move to the right-hand side.
                    (true, false) => {
                        for j in 0..c {
                            rhs[(index[row], j)] -= q * values[(col, j)];
                        }
                    }
                    _ => {}
                }
            }
        }
        let q = SparseColMat::<usize, f64>::try_new_from_triplets(free.len(), free.len(), &trip)
            .map_err(|e| Error::Solver(format!("diffusion matrix: {e:?}")))?;
        let mut chol = SparseCholesky::analyse(q.as_ref())?;
        chol.factor(q.as_ref()).map_err(|_| {
            Error::param(
                "diffusion",
                "a connected piece of the mesh has no fixed vertex (the problem is singular)",
            )
        })?;
        let mut col = vec![0.0; free.len()];
        for j in 0..c {
            for (i, v) in col.iter_mut().enumerate() {
                *v = rhs[(i, j)];
            }
            chol.solve_in_place(&mut col)?;
            for (i, &v) in free.iter().enumerate() {
                out[(v, j)] = col[i];
            }
        }
        Ok(out)
    }

    /// The momentum-leak weight D of complementary dynamics: 1 − (the boundary indicator
    /// diffused for a time `time`, i.e. over a length √time), rescaled to [0, 1], so D = 0 on
    /// the surface — where the rig's momentum may leak into the secondary motion — and → 1
    /// deep inside. `mesh` is the mesh the operators were built on.
    pub fn momentum_leak(&self, mesh: &TetMesh, time: f64) -> Result<Vec<f64>> {
        if !(time.is_finite() && time > 0.0) {
            return Err(Error::param(
                "rig.leak_time",
                format!("the diffusion time must be positive, got {time}"),
            ));
        }
        let on = &boundary_vertices(mesh);
        if on.iter().all(|&b| b) {
            return Err(Error::param(
                "rig.leak",
                "the mesh has no interior vertex, so the momentum-leak weight vanishes \
                 everywhere (set leak = false for D = I)",
            ));
        }
        let indicator = Mat::<f64>::from_fn(on.len(), 1, |i, _| f64::from(on[i] as u8));
        let mut phi = self.diffuse(on, &indicator, Some(time))?;
        for i in 0..phi.nrows() {
            phi[(i, 0)] = 1.0 - phi[(i, 0)];
        }
        normalize_columns(&mut phi);
        Ok((0..phi.nrows()).map(|i| phi[(i, 0)]).collect())
    }
}

/// Rescales every column to [0, 1] (fast_cody's normalization of diffused weights); constant
/// columns are left as they are.
pub fn normalize_columns(w: &mut Mat<f64>) {
    for j in 0..w.ncols() {
        let col = w.col(j);
        let lo = col.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = col.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if hi - lo > 1e-300 {
            for i in 0..w.nrows() {
                w[(i, j)] = (w[(i, j)] - lo) / (hi - lo);
            }
        }
    }
}

/// Vertices on the boundary surface.
pub fn boundary_vertices(mesh: &TetMesh) -> Vec<bool> {
    let mut on = vec![false; mesh.num_vertices()];
    for f in boundary_faces(mesh) {
        for v in f {
            on[v as usize] = true;
        }
    }
    on
}
