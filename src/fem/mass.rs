//! Mass matrices: lumped (ρ·vol/4 to each corner) and consistent (ρ·vol/20·(1 + δ_ab)).

use super::ElementGeometry;
use crate::linalg::{BlockMatrix, Pattern, assembly::ElementMatrix};
use crate::mesh::TetMesh;
use std::sync::Arc;

/// Lumped mass per mesh vertex (the same for its three DOFs).
pub fn lumped_vertex_masses(mesh: &TetMesh, geom: &ElementGeometry, density: &[f64]) -> Vec<f64> {
    let mut m = vec![0.0; mesh.num_vertices()];
    // Sequential on purpose: a fixed summation order keeps results independent of threads, and
    // this O(tets) loop is far from any bottleneck.
    for (t, tet) in mesh.tets.iter().enumerate() {
        let share = density[t] * geom.volume[t] / 4.0;
        for &v in tet {
            m[v as usize] += share;
        }
    }
    m
}

/// Consistent mass matrix on `pattern`'s free DOFs.
pub fn consistent_mass(
    pattern: &Arc<Pattern>,
    geom: &ElementGeometry,
    density: &[f64],
) -> BlockMatrix {
    pattern.assemble_matrix(geom.num_tets(), |t| {
        let c = density[t] * geom.volume[t] / 20.0;
        let mut me = ElementMatrix::zeros();
        for a in 0..4 {
            for b in 0..4 {
                let w = if a == b { 2.0 * c } else { c };
                for i in 0..3 {
                    me[(3 * a + i, 3 * b + i)] = w;
                }
            }
        }
        me
    })
}
