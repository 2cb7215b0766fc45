//! Vertex-level (n × n) operators L whose Kronecker product L ⊗ I₃ is the 3n operator: the ARAP
//! (vector) Laplacian and the mass matrices. Reduced integrators project them as Bᵀ(L ⊗ I₃)B.

use super::ElementGeometry;
use super::mass;
use crate::fem::MassKind;
use crate::linalg::{DofMap, Pattern};
use crate::mesh::TetMesh;
use faer::sparse::{SparseColMat, Triplet};
use std::sync::Arc;

/// Assembles Σ_t (per-tet 4×4 block) on all vertices: one parallel, deterministic scalar
/// assembly path for every vertex-level operator.
fn assemble_scalar(
    mesh: &TetMesh,
    element: impl Fn(usize) -> [[f64; 4]; 4] + Sync,
) -> SparseColMat<usize, f64> {
    Pattern::new(&mesh.tets, DofMap::all_free(mesh.num_vertices()))
        .assemble_scalar(mesh.num_tets(), element)
}

/// L_ab = Σ_t 2 V_t μ_t g_a·g_b: the Hessian of Σ_t V_t μ_t ‖∇u_t‖² (ARAP's quadratic part).
pub fn arap_laplacian(
    mesh: &TetMesh,
    geom: &Arc<ElementGeometry>,
    mu: &[f64],
) -> SparseColMat<usize, f64> {
    assemble_scalar(mesh, |t| {
        let g = &geom.grads[t];
        let w = 2.0 * geom.volume[t] * mu[t];
        let mut x = [[0.0; 4]; 4];
        for a in 0..4 {
            for b in 0..4 {
                x[a][b] = w * g[a].dot(&g[b]);
            }
        }
        x
    })
}

/// The scalar mass operator: diagonal lumped masses, or the consistent mass ρV/20 (1 + δ_ab).
pub fn vertex_mass_operator(
    mesh: &TetMesh,
    geom: &ElementGeometry,
    density: &[f64],
    kind: MassKind,
) -> SparseColMat<usize, f64> {
    match kind {
        MassKind::Lumped => {
            let m = mass::lumped_vertex_masses(mesh, geom, density);
            let trip: Vec<Triplet<usize, usize, f64>> = m
                .iter()
                .enumerate()
                .map(|(i, &v)| Triplet::new(i, i, v))
                .collect();
            SparseColMat::try_new_from_triplets(m.len(), m.len(), &trip)
                .expect("diagonal triplets are valid")
        }
        MassKind::Consistent => assemble_scalar(mesh, |t| {
            mass::consistent_element(density[t], geom.volume[t])
        }),
    }
}
