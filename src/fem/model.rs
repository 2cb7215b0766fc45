//! The elastic energy of a whole mesh, E(x) = Σ_t vol_t Ψ(F_t(x)), with per-tet element
//! forces and (projected) Hessians for assembly. Sums use fixed chunks so totals do not depend
//! on the number of threads.

use super::{ElementGeometry, EnergyModel, Lame};
use crate::error::{Error, Result};
use crate::linalg::assembly::{ElementMatrix, ElementVector};
use crate::mesh::TetMesh;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use std::sync::Arc;

/// Tets per chunk in deterministic reductions.
const CHUNK: usize = 4096;

#[derive(Debug, Clone)]
pub struct ElasticModel {
    pub energy: EnergyModel,
    pub geometry: Arc<ElementGeometry>,
    pub lame: Vec<Lame>,
    tets: Arc<Vec<[u32; 4]>>,
}

fn corners(tet: &[u32; 4], x: &[f64]) -> [Vector3<f64>; 4] {
    tet.map(|v| {
        let i = 3 * v as usize;
        Vector3::new(x[i], x[i + 1], x[i + 2])
    })
}

fn bad_tet(t: usize) -> Error {
    Error::Solver(format!("tet {t} has a non-finite deformation gradient"))
}

impl ElasticModel {
    pub fn new(
        mesh: &TetMesh,
        geometry: Arc<ElementGeometry>,
        energy: EnergyModel,
        lame: Vec<Lame>,
    ) -> Self {
        assert_eq!(lame.len(), mesh.num_tets());
        ElasticModel {
            energy,
            geometry,
            lame,
            tets: Arc::new(mesh.tets.clone()),
        }
    }

    pub fn num_tets(&self) -> usize {
        self.tets.len()
    }

    pub fn deformation_gradient(&self, t: usize, x: &[f64]) -> Matrix3<f64> {
        self.geometry
            .deformation_gradient(t, &corners(&self.tets[t], x))
    }

    /// Total elastic energy at positions `x` (flat, 3 per vertex).
    pub fn energy(&self, x: &[f64]) -> Result<f64> {
        let partial: Vec<Result<f64>> = (0..self.num_tets())
            .into_par_iter()
            .chunks(CHUNK)
            .map(|ts| {
                let mut s = 0.0;
                for t in ts {
                    let f = self.deformation_gradient(t, x);
                    s += self.geometry.volume[t]
                        * self
                            .energy
                            .density(&f, self.lame[t])
                            .ok_or_else(|| bad_tet(t))?;
                }
                Ok(s)
            })
            .collect();
        partial.into_iter().sum()
    }

    /// Element force vectors ∂E_t/∂x_t (12 per tet) and the total energy.
    pub fn element_gradients(&self, x: &[f64]) -> Result<(f64, Vec<ElementVector>)> {
        let per: Vec<Result<(f64, ElementVector)>> = (0..self.num_tets())
            .into_par_iter()
            .map(|t| {
                let f = self.deformation_gradient(t, x);
                let (psi, p) = self
                    .energy
                    .density_and_stress(&f, self.lame[t])
                    .ok_or_else(|| bad_tet(t))?;
                let vol = self.geometry.volume[t];
                let mut g = ElementVector::zeros();
                for (a, ga) in self.geometry.grads[t].iter().enumerate() {
                    let fa = p * ga * vol;
                    g.fixed_rows_mut::<3>(3 * a).copy_from(&fa);
                }
                Ok((vol * psi, g))
            })
            .collect();
        let mut grads = Vec::with_capacity(per.len());
        let mut energy_chunks = Vec::with_capacity(per.len() / CHUNK + 1);
        let mut acc = 0.0;
        for (i, r) in per.into_iter().enumerate() {
            let (e, g) = r?;
            acc += e;
            if (i + 1) % CHUNK == 0 {
                energy_chunks.push(acc);
                acc = 0.0;
            }
            grads.push(g);
        }
        energy_chunks.push(acc);
        Ok((energy_chunks.iter().sum(), grads))
    }

    /// Element Hessian of tet `t` (12×12, corner-major), PSD-projected when `project`.
    pub fn element_hessian(&self, t: usize, x: &[f64], project: bool) -> Result<ElementMatrix> {
        let g = &self.geometry.grads[t];
        let vol = self.geometry.volume[t];
        let l = self.lame[t];
        if self.energy == EnergyModel::Linear {
            // K_ab = vol [μ (g_a·g_b) I + μ g_b g_aᵀ + λ g_a g_bᵀ]: constant, so x is not read.
            let mut k = ElementMatrix::zeros();
            for a in 0..4 {
                for b in 0..4 {
                    let blk = Matrix3::identity() * (l.mu * g[a].dot(&g[b]))
                        + g[b] * g[a].transpose() * l.mu
                        + g[a] * g[b].transpose() * l.lambda;
                    k.fixed_view_mut::<3, 3>(3 * a, 3 * b)
                        .copy_from(&(blk * vol));
                }
            }
            return Ok(k);
        }
        let f = self.deformation_gradient(t, x);
        let h = self
            .energy
            .hessian(&f, l, project)
            .ok_or_else(|| bad_tet(t))?;
        // K[(3a+i),(3b+k)] = vol Σ_jl H[(i+3j),(k+3l)] g_a[j] g_b[l]
        let mut k = ElementMatrix::zeros();
        for a in 0..4 {
            for b in 0..4 {
                for i in 0..3 {
                    for kk in 0..3 {
                        let mut s = 0.0;
                        for j in 0..3 {
                            let gaj = g[a][j];
                            for l2 in 0..3 {
                                s += h[(i + 3 * j, kk + 3 * l2)] * gaj * g[b][l2];
                            }
                        }
                        k[(3 * a + i, 3 * b + kk)] = vol * s;
                    }
                }
            }
        }
        Ok(k)
    }

    /// All element Hessians at `x`, in parallel.
    pub fn element_hessians(&self, x: &[f64], project: bool) -> Result<Vec<ElementMatrix>> {
        let mut out = vec![ElementMatrix::zeros(); self.num_tets()];
        self.element_hessians_into(x, project, &mut out)?;
        Ok(out)
    }

    /// [`Self::element_hessians`] into a reused buffer (Newton calls this every iteration;
    /// reallocating ~1 KB per tet each time costs page faults on large meshes).
    pub fn element_hessians_into(
        &self,
        x: &[f64],
        project: bool,
        out: &mut [ElementMatrix],
    ) -> Result<()> {
        out.par_iter_mut().enumerate().try_for_each(|(t, k)| {
            *k = self.element_hessian(t, x, project)?;
            Ok(())
        })
    }
}

/// Rest-state linear-elasticity stiffness K on `pattern` (the Hessian of the linear energy).
pub fn stiffness_matrix(
    mesh: &TetMesh,
    geometry: Arc<ElementGeometry>,
    lame: Vec<Lame>,
    pattern: &Arc<crate::linalg::Pattern>,
) -> crate::linalg::BlockMatrix {
    let model = ElasticModel::new(mesh, geometry, EnergyModel::Linear, lame);
    pattern.assemble_matrix(mesh.num_tets(), |t| {
        model
            .element_hessian(t, &[], false)
            .expect("the linear element Hessian never reads positions")
    })
}

/// H_w = Σ_d P_dᵀ K P_d, the sum of the rest stiffness K's three diagonal blocks (n × n on the
/// vertex graph, the operator of skinning eigenmodes), assembled from the traces of each
/// element's 3×3 blocks: K itself (9× the values) is never formed. Equals
/// `stiffness_matrix(..).block_traces()`.
pub fn stiffness_block_traces(
    mesh: &TetMesh,
    geometry: Arc<ElementGeometry>,
    lame: Vec<Lame>,
    pattern: &Arc<crate::linalg::Pattern>,
) -> faer::sparse::SparseColMat<usize, f64> {
    let model = ElasticModel::new(mesh, geometry, EnergyModel::Linear, lame);
    pattern.assemble_scalar(mesh.num_tets(), |t| {
        let ke = model
            .element_hessian(t, &[], false)
            .expect("the linear element Hessian never reads positions");
        std::array::from_fn(|a| {
            std::array::from_fn(|b| (0..3).map(|d| ke[(3 * a + d, 3 * b + d)]).sum())
        })
    })
}
