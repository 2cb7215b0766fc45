//! Per-tet rest geometry: volume and shape-function gradients (from Dm⁻¹), computed once.

use crate::error::{Error, Result};
use crate::mesh::TetMesh;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// Rest volume and the constant gradients g_a of the four linear shape functions of each tet.
/// The deformation gradient of positions x is F = Σ_a x_a g_aᵀ.
#[derive(Debug, Clone)]
pub struct ElementGeometry {
    pub volume: Vec<f64>,
    pub grads: Vec<[Vector3<f64>; 4]>,
    /// Dm⁻¹ with Dm = [X₁−X₀, X₂−X₀, X₃−X₀].
    pub dm_inv: Vec<Matrix3<f64>>,
}

impl ElementGeometry {
    /// Fails (naming the tet) on a zero-volume or inverted rest tet, which would make Dm⁻¹
    /// meaningless; validated meshes never do.
    pub fn new(mesh: &TetMesh) -> Result<Self> {
        type PerTet = (f64, [Vector3<f64>; 4], Matrix3<f64>);
        let per: Vec<Result<PerTet>> = (0..mesh.num_tets())
            .into_par_iter()
            .map(|t| {
                let p = mesh.tet_corners(t).map(Vector3::from);
                let dm = Matrix3::from_columns(&[p[1] - p[0], p[2] - p[0], p[3] - p[0]]);
                let vol = dm.determinant() / 6.0;
                if vol.is_nan() || vol <= 0.0 {
                    return Err(Error::mesh(format!(
                        "tet {t} has non-positive rest volume {vol:e}"
                    )));
                }
                let inv = dm
                    .try_inverse()
                    .ok_or_else(|| Error::mesh(format!("tet {t} is degenerate")))?;
                let g1 = inv.row(0).transpose();
                let g2 = inv.row(1).transpose();
                let g3 = inv.row(2).transpose();
                Ok((vol, [-(g1 + g2 + g3), g1, g2, g3], inv))
            })
            .collect();
        let mut geom = ElementGeometry {
            volume: Vec::with_capacity(per.len()),
            grads: Vec::with_capacity(per.len()),
            dm_inv: Vec::with_capacity(per.len()),
        };
        for r in per {
            let (v, g, i) = r?;
            geom.volume.push(v);
            geom.grads.push(g);
            geom.dm_inv.push(i);
        }
        Ok(geom)
    }

    pub fn num_tets(&self) -> usize {
        self.volume.len()
    }

    /// The displacement gradient at every vertex of a field `u` (flat 3n): the volume-weighted
    /// mean of its tets' constant gradients Σ_a u_a g_aᵀ, 9 values ∂u_c/∂X_d at 3c + d per
    /// vertex (exact for an affine field). What CROM's gradient loss is trained against.
    pub fn vertex_gradients(&self, mesh: &TetMesh, u: &[f64]) -> Vec<f64> {
        let n = mesh.num_vertices();
        let mut weight = vec![0.0; n];
        let mut g = vec![0.0; 9 * n];
        for (t, tet) in mesh.tets.iter().enumerate() {
            let mut grad = [0.0; 9];
            for (a, &v) in tet.iter().enumerate() {
                let ga = self.grads[t][a];
                for c in 0..3 {
                    for d in 0..3 {
                        grad[3 * c + d] += u[3 * v as usize + c] * ga[d];
                    }
                }
            }
            for &v in tet {
                weight[v as usize] += self.volume[t];
                for k in 0..9 {
                    g[9 * v as usize + k] += self.volume[t] * grad[k];
                }
            }
        }
        for (v, w) in weight.iter().enumerate() {
            if *w > 0.0 {
                g[9 * v..9 * v + 9].iter_mut().for_each(|x| *x /= w);
            }
        }
        g
    }

    /// Deformation gradient of tet `t` for corner positions `x` (each a 3-vector).
    #[inline]
    pub fn deformation_gradient(&self, t: usize, x: &[Vector3<f64>; 4]) -> Matrix3<f64> {
        let g = &self.grads[t];
        x[0] * g[0].transpose()
            + x[1] * g[1].transpose()
            + x[2] * g[2].transpose()
            + x[3] * g[3].transpose()
    }
}
