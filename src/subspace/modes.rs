//! Eigenmode subspaces: displacement modes K U = M U Λ (3n DOFs, optionally pinned) and
//! skinning eigenmodes H_w W = M_w W Λ with H_w the sum of K's diagonal blocks (n DOFs).

use super::{DenseBasis, SkinningBasis};
use crate::error::{Error, Result};
use crate::fem::MassKind;
use crate::fem::{
    ElementGeometry, Lame, MaterialField, mass, stiffness_block_traces, stiffness_matrix,
};
use crate::linalg::dense::orthonormal_range;
use crate::linalg::eigen::{EigenPairs, EigenProblem, Mass, polynomial_trial, smallest_eigenpairs};
use crate::linalg::ordering::FillOrdering;
use crate::linalg::{DofMap, Pattern};

/// Singular values of the rig constraint below this fraction of the largest count as
/// dependent.
pub const CONSTRAINT_RANK_TOL: f64 = 1e-10;
use crate::mesh::TetMesh;
use faer::Mat;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModeKind {
    Displacement,
    Skinning,
}

#[derive(Debug, Clone)]
pub struct ModeOptions {
    pub kind: ModeKind,
    pub count: usize,
    /// Pinned vertices, eliminated from the eigenproblem: displacement modes and skinning weights
    /// vanish there.
    pub pinned: Option<Vec<bool>>,
    /// Make the eigenmodes orthogonal to a rig (complementary dynamics): skinning modes through
    /// their weights, displacement modes as 3n fields (Jᵀ M D u = 0, the free vibrations of
    /// the secondary motion).
    pub rig: Option<RigOrthogonality>,
    /// B of K U = B U Λ: lumped (diagonal) or consistent (sparse; not with a rig).
    pub mass: MassKind,
}

/// A linear-blend-skinning rig u_i = Σ_k ω_ik T_k [X_i; 1] (Jacobian J, 3n × 12b) and the
/// momentum-leak weight D (per vertex). The modes B must satisfy Jᵀ M D B z = 0 for all z.
/// Block (k, j) of JᵀMDB is Σ_i m_i d_i ω_ik w_ij X̄_i X̄_iᵀ ⊗ I₃, so the condition is the linear
/// constraint Cᵀ w_j = 0 on every weight column, with the 10 columns per handle
/// c_{k,ab}(i) = m_i d_i ω_ik X̄_ia X̄_ib (a ≤ b, X̄ = [X; 1]).
#[derive(Debug, Clone)]
pub struct RigOrthogonality {
    /// n × b rig weights (a single affine handle: one column of ones).
    pub handle_weights: Mat<f64>,
    /// Per-vertex D (1 everywhere for D = I).
    pub leak_weight: Vec<f64>,
}

impl RigOrthogonality {
    /// The constraint on a displacement field (3n): an orthonormal basis of range(D M J).
    fn displacement_constraint(&self, mesh: &TetMesh, masses: &[f64]) -> Result<Mat<f64>> {
        self.validate(mesh.num_vertices())?;
        let mass_times = |v: &[f64]| -> Vec<f64> {
            v.iter()
                .enumerate()
                .map(|(i, x)| masses[i / 3] * x)
                .collect()
        };
        crate::rig::constraint_range(
            &mesh.vertices,
            &self.handle_weights,
            &self.leak_weight,
            mass_times,
        )
        .ok_or_else(|| {
            Error::param(
                "rig",
                "the rig constraint vanishes (D is zero wherever the rig acts)",
            )
        })
    }

    fn validate(&self, n: usize) -> Result<()> {
        if self.handle_weights.nrows() != n || self.leak_weight.len() != n {
            return Err(Error::param(
                "rig",
                format!("rig weights must have one row per vertex ({n})"),
            ));
        }
        if self
            .handle_weights
            .col_iter()
            .any(|c| c.iter().any(|v| !v.is_finite()))
            || self.leak_weight.iter().any(|d| !d.is_finite() || *d < 0.0)
        {
            return Err(Error::param(
                "rig",
                "weights must be finite and D non-negative",
            ));
        }
        Ok(())
    }

    /// The constraint on the weight columns of skinning modes (n × ≤ 10b).
    fn constraint(&self, mesh: &TetMesh, masses: &[f64]) -> Result<Mat<f64>> {
        let n = mesh.num_vertices();
        self.validate(n)?;
        let b = self.handle_weights.ncols();
        let mut c = Mat::<f64>::zeros(n, 10 * b);
        // The quadratic monomials span the same space in any affine frame; in the mesh's centred,
        // scaled one they are of one size, so the rank cut-off below is relative to geometry,
        // not to where the mesh sits or its units.
        let frame = crate::subspace::Frame::fit(&mesh.vertices);
        for i in 0..n {
            let xh = frame.homogeneous(mesh.vertices[i]);
            for k in 0..b {
                let s = masses[i] * self.leak_weight[i] * self.handle_weights[(i, k)];
                let mut col = 10 * k;
                for a in 0..4 {
                    for bb in a..4 {
                        c[(i, col)] = s * xh[a] * xh[bb];
                        col += 1;
                    }
                }
            }
        }
        // Orthonormal columns: dependent ones (bones dependent on this mesh, or a leak weight
        // that vanishes where a bone acts) are dropped, and the Schur complement's conditioning
        // reflects the geometry, not the units.
        orthonormal_range(&c, CONSTRAINT_RANK_TOL).ok_or_else(|| {
            Error::param(
                "rig",
                "the rig constraint vanishes (D is zero wherever the rig acts)",
            )
        })
    }
}

pub struct Modes {
    pub kind: ModeKind,
    pub pairs: EigenPairs,
    pub assembly_s: f64,
    pub dofs: DofMap,
}

impl Modes {
    /// The displacement-mode basis as 3n fields (pinned vertices get zero rows).
    pub fn displacement_basis(&self, n: usize) -> DenseBasis {
        let k = self.pairs.vectors.ncols();
        let mut cols = Mat::<f64>::zeros(3 * n, k);
        for (f, &v) in self.dofs.free_vertices.iter().enumerate() {
            for d in 0..3 {
                for j in 0..k {
                    cols[(3 * v as usize + d, j)] = self.pairs.vectors[(3 * f + d, j)];
                }
            }
        }
        DenseBasis { columns: cols }
    }

    /// A basis read back from storage: `free` lists the vertices the vectors' rows belong to
    /// (indices already checked against `num_vertices`); timings are zero.
    pub fn from_stored(
        kind: ModeKind,
        values: Vec<f64>,
        vectors: Mat<f64>,
        residuals: Vec<f64>,
        shift: f64,
        free: &[u32],
        num_vertices: usize,
    ) -> Self {
        let mut pinned = vec![true; num_vertices];
        free.iter().for_each(|&v| pinned[v as usize] = false);
        Modes {
            kind,
            pairs: EigenPairs {
                values,
                vectors,
                residuals,
                shift,
                factorization_s: 0.0,
                eigensolve_s: 0.0,
                factor_len: 0,
                operator_applications: 0,
            },
            assembly_s: 0.0,
            dofs: DofMap::from_pinned(&pinned),
        }
    }

    /// The skinning basis (weights = the scalar eigenvectors; zero at pinned vertices).
    pub fn skinning_basis(&self, mesh: &TetMesh) -> SkinningBasis {
        SkinningBasis::normalized(
            mesh.vertices.clone(),
            &self.vertex_weights(mesh.num_vertices()),
        )
    }

    /// Skinning weights on all n vertices (pinned rows zero).
    pub fn vertex_weights(&self, n: usize) -> Mat<f64> {
        let m = self.pairs.vectors.ncols();
        let mut w = Mat::<f64>::zeros(n, m);
        for (f, &v) in self.dofs.free_vertices.iter().enumerate() {
            for j in 0..m {
                w[(v as usize, j)] = self.pairs.vectors[(f, j)];
            }
        }
        w
    }

    /// Per-vertex clustering features (n × f, row-major): each non-rigid mode's values divided by
    /// its eigenvalue squared, so that low-frequency modes, whose strain dominates the motion,
    /// dominate the distance (Fast Complementary Dynamics' choice). Modes with eigenvalue ≈ 0
    /// (constants, rigid motions) carry no strain and are left out.
    pub fn cluster_features(&self, n: usize) -> (Vec<f64>, usize) {
        let vals = &self.pairs.values;
        let top = vals.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
        let keep: Vec<usize> = (0..vals.len()).filter(|&j| vals[j] > 1e-8 * top).collect();
        let per_vertex = match self.kind {
            ModeKind::Skinning => 1,
            ModeKind::Displacement => 3,
        };
        let f = per_vertex * keep.len();
        let mut out = vec![0.0; n * f];
        for (fi, &v) in self.dofs.free_vertices.iter().enumerate() {
            for (q, &j) in keep.iter().enumerate() {
                let s = 1.0 / (vals[j] * vals[j]);
                for d in 0..per_vertex {
                    out[v as usize * f + per_vertex * q + d] =
                        self.pairs.vectors[(per_vertex * fi + d, j)] * s;
                }
            }
        }
        (out, f)
    }
}

/// `assemble` on the materials and, when given, on the softened ones (the shift estimate's
/// operator), with the fill-reducing ordering of `pattern` for `per_vertex` unknowns per vertex
/// computed meanwhile: it needs only the mesh, so METIS runs on one core while the other
/// assembles.
fn assemble_with_ordering<T: Send>(
    pattern: &Pattern,
    per_vertex: usize,
    lame: Vec<Lame>,
    softened: Option<Vec<Lame>>,
    assemble: impl Fn(Vec<Lame>) -> T + Sync,
) -> Result<(Option<FillOrdering>, T, Option<T>)> {
    let (ordering, (a, soft)) = rayon::join(
        || pattern.fill_ordering(per_vertex),
        || (assemble(lame), softened.map(&assemble)),
    );
    Ok((ordering?, a, soft))
}

pub fn compute_modes(
    mesh: &TetMesh,
    materials: &MaterialField,
    opts: &ModeOptions,
) -> Result<Modes> {
    for (t, m) in materials.materials.iter().enumerate() {
        m.validated("")
            .map_err(|e| Error::param(format!("material of tet {t}"), e.to_string()))?;
    }
    let t0 = Instant::now();
    let n = mesh.num_vertices();
    let geom = Arc::new(ElementGeometry::new(mesh)?);
    let masses = mass::lumped_vertex_masses(mesh, &geom, &materials.density());
    // For heterogeneous materials the shift is estimated on the stiffness softened to E_min.
    let youngs = materials.youngs();
    let e_min = youngs.iter().copied().fold(f64::INFINITY, f64::min);
    let heterogeneous = youngs.iter().any(|&e| e > e_min * (1.0 + 1e-12));
    let softened = || {
        let mut soft = materials.clone();
        soft.materials.iter_mut().for_each(|m| m.youngs = e_min);
        soft.lame()
    };
    // Pinned vertices are left out (Dirichlet): every mode then vanishes there.
    let dofs = match &opts.pinned {
        Some(p) => DofMap::from_pinned(p),
        None => DofMap::all_free(n),
    };
    // Rig orthogonality as a constraint on the unknowns: 3 per free vertex for displacement
    // modes, 1 (the weight) for skinning modes.
    let per_vertex = match opts.kind {
        ModeKind::Displacement => 3,
        ModeKind::Skinning => 1,
    };
    let constraint = opts
        .rig
        .as_ref()
        .map(|r| match opts.kind {
            ModeKind::Displacement => r.displacement_constraint(mesh, &masses),
            ModeKind::Skinning => r.constraint(mesh, &masses),
        })
        .transpose()?
        .map(|c| {
            Mat::<f64>::from_fn(per_vertex * dofs.num_free(), c.ncols(), |i, j| {
                let v = dofs.free_vertices[i / per_vertex] as usize;
                c[(per_vertex * v + i % per_vertex, j)]
            })
        });
    let pattern = Pattern::new(&mesh.tets, dofs.clone());
    let free_rest: Vec<[f64; 3]> = dofs
        .free_vertices
        .iter()
        .map(|&v| mesh.vertices[v as usize])
        .collect();
    match opts.kind {
        ModeKind::Displacement => {
            let (ordering, k, soft) = assemble_with_ordering(
                &pattern,
                3,
                materials.lame(),
                heterogeneous.then(softened),
                |lame| stiffness_matrix(mesh, geom.clone(), lame, &pattern),
            )?;
            let b: Vec<f64> = dofs
                .free_vertices
                .iter()
                .flat_map(|&v| [masses[v as usize]; 3])
                .collect();
            let assembly_s = t0.elapsed().as_secs_f64();
            let consistent = (opts.mass == MassKind::Consistent)
                .then(|| mass::consistent_mass(&pattern, &geom, &materials.density()));
            let pairs = smallest_eigenpairs(&EigenProblem {
                a: k.as_faer(),
                b: match &consistent {
                    Some(m) => Mass::Sparse(m.as_faer()),
                    None => Mass::Diagonal(&b),
                },
                count: opts.count,
                trial: &polynomial_trial(&free_rest, 3),
                estimate_on: soft.as_ref().map(|s| s.as_faer()),
                constraint: constraint.as_ref(),
                ordering: ordering.as_ref(),
            })?;
            Ok(Modes {
                kind: opts.kind,
                pairs,
                assembly_s,
                dofs,
            })
        }
        ModeKind::Skinning => {
            let free = |v: &u32| *v as usize;
            let free_masses: Vec<f64> =
                dofs.free_vertices.iter().map(|v| masses[free(v)]).collect();
            let (ordering, hw, soft) = assemble_with_ordering(
                &pattern,
                1,
                materials.lame(),
                heterogeneous.then(softened),
                |lame| stiffness_block_traces(mesh, geom.clone(), lame, &pattern),
            )?;
            let assembly_s = t0.elapsed().as_secs_f64();
            let consistent = (opts.mass == MassKind::Consistent).then(|| {
                let density = materials.density();
                pattern.assemble_scalar(mesh.num_tets(), |t| {
                    mass::consistent_element(density[t], geom.volume[t])
                })
            });
            let pairs = smallest_eigenpairs(&EigenProblem {
                a: hw.as_ref(),
                b: match &consistent {
                    Some(m) => Mass::Sparse(m.as_ref()),
                    None => Mass::Diagonal(&free_masses),
                },
                count: opts.count,
                trial: &polynomial_trial(&free_rest, 1),
                estimate_on: soft.as_ref().map(|s| s.as_ref()),
                constraint: constraint.as_ref(),
                ordering: ordering.as_ref(),
            })?;
            Ok(Modes {
                kind: opts.kind,
                pairs,
                assembly_s,
                dofs,
            })
        }
    }
}
