//! Mass matrices: lumped (ρ·vol/4 to each corner) and consistent (ρ·vol/20·(1 + δ_ab)).

/// Which mass matrix: lumped (diagonal; what complementary dynamics and the rig-orthogonal modes
/// use) or consistent (sparse). Here, beside the matrices, because the element code, the
/// eigenmodes and both integrators all choose by it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MassKind {
    Lumped,
    Consistent,
}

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

/// The consistent element mass per corner pair (a, b): ρV/20 · (1 + δ_ab), times I₃ in 3D.
pub fn consistent_element(density: f64, volume: f64) -> [[f64; 4]; 4] {
    let c = density * volume / 20.0;
    let mut x = [[c; 4]; 4];
    for (a, row) in x.iter_mut().enumerate() {
        row[a] = 2.0 * c;
    }
    x
}

/// Consistent mass matrix on `pattern`'s free DOFs.
pub fn consistent_mass(
    pattern: &Arc<Pattern>,
    geom: &ElementGeometry,
    density: &[f64],
) -> BlockMatrix {
    pattern.assemble_matrix(geom.num_tets(), |t| {
        let x = consistent_element(density[t], geom.volume[t]);
        let mut me = ElementMatrix::zeros();
        for a in 0..4 {
            for b in 0..4 {
                for i in 0..3 {
                    me[(3 * a + i, 3 * b + i)] = x[a][b];
                }
            }
        }
        me
    })
}

/// Gravity on the lumped masses plus optional flat 3n loads; loads must be finite, 3 per vertex.
pub fn external_forces(
    vertex_mass: &[f64],
    gravity: [f64; 3],
    loads: Option<&[f64]>,
) -> crate::error::Result<Vec<f64>> {
    let mut f: Vec<f64> = vertex_mass
        .iter()
        .flat_map(|&m| [m * gravity[0], m * gravity[1], m * gravity[2]])
        .collect();
    if let Some(l) = loads {
        if l.len() != f.len() || l.iter().any(|x| !x.is_finite()) {
            return Err(crate::error::Error::param(
                "force",
                "loads must be finite, 3 per vertex",
            ));
        }
        f.iter_mut().zip(l).for_each(|(f, l)| *f += l);
    }
    Ok(f)
}
