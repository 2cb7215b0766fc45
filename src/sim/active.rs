//! The active energy of modal actuation (Benchekroun et al., "Actuators à la Mode", 2024):
//!
//!   E_a(z, a) = Σ_d min_{R_d} Σ_{t∈d} w_t ‖F_t(z) − R_d Y_t(a)‖²,   Y_t(a) = I + Σ_i a_i ∇D_i|_t,
//!
//! with w_t = γ_t V_t, D the actuation modes and d the *active clusters*. The target Y is the
//! deformation the modes ask for; R_d lets each cluster reach it in any orientation, so the
//! muscles act in the body's frame, not the world's.
//!
//! Everything is linear in z for fixed a, and linear in a for fixed z, so it reduces exactly:
//! with P_{d,i} z = Σ_{t∈d} w_t (∇(Bz)|_t) G_tiᵀ (G_t0 = I, G_ti = ∇D_i|_t; 9 × k each,
//! precomputed) and c_{d,i} = Σ_{t∈d} w_t G_tiᵀ, the fit matrix is
//! C_d = Σ_t w_t F_t Y_tᵀ = Σ_i a_i (c_{d,i} + P_{d,i} z), R_d = polar(C_d) (local step), and
//! the energy's gradient at the optimal rotations is L_γ z + 2 P_{d,0}ᵀ vec(I) − 2 Σ_d P_d(a)ᵀ
//! vec(R_d) with P_d(a) = Σ_i a_i P_{d,i} (global step). L_γ = Bᵀ(L_γ ⊗ I)B is constant, so the
//! local-global global matrix stays constant; the per-step cost is combining P_d(a) (r_a·(m_a+1)
//! 9×k products) and per iteration one 9 × k product per active cluster.

use crate::cubature::Clusters;
use crate::error::{Error, Result};
use crate::fem::ElementGeometry;
use crate::linalg::small::{polar_rotation_near, signed_svd};
use crate::mesh::TetMesh;
use crate::subspace::Subspace;
use faer::Mat;
use nalgebra::{Matrix3, Vector3};
use std::sync::Arc;

/// The precomputed reduction of [`E_a`](self) in some coordinates w of the subspace.
#[derive(Clone)]
pub struct ActiveMaps {
    /// m_a + 1: the identity and the actuation modes.
    terms: usize,
    /// P_{d,i} in w coordinates, index d·terms + i, each 9 × k (rows: column-major vec of 3 × 3).
    maps: Vec<Mat<f64>>,
    /// c_{d,i} = Σ_t w_t G_tiᵀ.
    offsets: Vec<Matrix3<f64>>,
    /// Σ_t w_t ⟨G_ti, G_tj⟩ per cluster ((m_a+1)², for the energy's ‖Y‖² part).
    gram: Vec<Mat<f64>>,
    /// Σ_t w_t per cluster.
    weight: Vec<f64>,
    /// The current step's P_d(a), c_d(a) and rotations.
    current: Vec<Mat<f64>>,
    current_offset: Vec<Matrix3<f64>>,
    activation: Vec<f64>,
    rotations: Vec<Matrix3<f64>>,
}

impl ActiveMaps {
    /// `modes`: the actuation modes D (3n × m_a); `weight`: w_t = γ_t V_t per tet (zero where not
    /// actuated); `clusters`: the active clusters; `to_coordinates(row_z, row_w)`: the map from a
    /// linear form on z to the same form on the simulation's coordinates w (z = T w: Tᵀ).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        mesh: &TetMesh,
        geom: &ElementGeometry,
        basis: &dyn Subspace,
        modes: &Mat<f64>,
        weight: &[f64],
        clusters: &Clusters,
        coordinates: usize,
        to_coordinates: &dyn Fn(&[f64], &mut [f64]),
    ) -> Result<Self> {
        let (n, nt, k) = (mesh.num_vertices(), mesh.num_tets(), basis.dim());
        if modes.nrows() != 3 * n {
            return Err(Error::param(
                "actuation.modes",
                format!("{} rows for {} vertices", modes.nrows(), n),
            ));
        }
        if weight.len() != nt || clusters.of_tet.len() != nt {
            return Err(Error::param(
                "actuation",
                "stiffness or clusters do not match the mesh",
            ));
        }
        if let Some(t) = weight.iter().position(|w| !(w.is_finite() && *w >= 0.0)) {
            return Err(Error::param(
                "actuation.stiffness",
                format!(
                    "tet {t}: must be finite and non-negative, got {}",
                    weight[t]
                ),
            ));
        }
        let terms = modes.ncols() + 1;
        let r = clusters.count;
        let (ptr, members) = clusters.members();
        let mut maps = Vec::with_capacity(r * terms);
        let mut offsets = Vec::with_capacity(r * terms);
        let mut gram = Vec::with_capacity(r);
        let mut cluster_weight = Vec::with_capacity(r);
        // Per vertex of the cluster, the coefficient vector of each term: (G_ti ∇N_c) summed over
        // the cluster's tets at that vertex, weighted; a row of P_{d,i} is then Σ_v coef_v[s] ×
        // (row r of B at v).
        let mut coef = vec![[0.0f64; 3]; n * terms];
        let mut touched: Vec<usize> = Vec::new();
        let mut seen = vec![false; n];
        let mut rows = vec![0.0; 3 * k];
        let mut row_z = vec![0.0; k];
        for d in 0..r {
            touched.clear();
            let mut off = vec![Matrix3::<f64>::zeros(); terms];
            let mut g = Mat::<f64>::zeros(terms, terms);
            let mut total = 0.0;
            for &t in &members[ptr[d]..ptr[d + 1]] {
                let t = t as usize;
                let w = weight[t];
                if w == 0.0 {
                    continue;
                }
                total += w;
                let tet = mesh.tets[t];
                let grads = &geom.grads[t];
                let mode_grads: Vec<Matrix3<f64>> = (0..terms)
                    .map(|i| {
                        if i == 0 {
                            Matrix3::identity()
                        } else {
                            let mut m = Matrix3::zeros();
                            for c in 0..4 {
                                let v = tet[c] as usize;
                                let dv = Vector3::new(
                                    modes[(3 * v, i - 1)],
                                    modes[(3 * v + 1, i - 1)],
                                    modes[(3 * v + 2, i - 1)],
                                );
                                m += dv * grads[c].transpose();
                            }
                            m
                        }
                    })
                    .collect();
                for i in 0..terms {
                    off[i] += w * mode_grads[i].transpose();
                    for j in 0..terms {
                        g[(i, j)] += w * mode_grads[i].dot(&mode_grads[j]);
                    }
                }
                for c in 0..4 {
                    let v = tet[c] as usize;
                    if !seen[v] {
                        seen[v] = true;
                        touched.push(v);
                        for i in 0..terms {
                            coef[v * terms + i] = [0.0; 3];
                        }
                    }
                    for i in 0..terms {
                        let y = w * (mode_grads[i] * grads[c]);
                        let e = &mut coef[v * terms + i];
                        e[0] += y[0];
                        e[1] += y[1];
                        e[2] += y[2];
                    }
                }
            }
            let mut zrows: Vec<Mat<f64>> = vec![Mat::zeros(9, k); terms];
            for &v in &touched {
                seen[v] = false;
                basis.vertex_rows(v, &mut rows);
                for (i, p) in zrows.iter_mut().enumerate() {
                    let e = coef[v * terms + i];
                    for s in 0..3 {
                        if e[s] == 0.0 {
                            continue;
                        }
                        for rr in 0..3 {
                            let src = &rows[rr * k..(rr + 1) * k];
                            let mut dst = p.row_mut(rr + 3 * s);
                            for j in 0..k {
                                dst[j] += e[s] * src[j];
                            }
                        }
                    }
                }
            }
            for p in zrows {
                let mut pw = Mat::<f64>::zeros(9, coordinates);
                let mut row_w = vec![0.0; coordinates];
                for row in 0..9 {
                    row_z
                        .iter_mut()
                        .zip(p.row(row).iter())
                        .for_each(|(a, b)| *a = *b);
                    to_coordinates(&row_z, &mut row_w);
                    pw.row_mut(row)
                        .iter_mut()
                        .zip(&row_w)
                        .for_each(|(a, b)| *a = *b);
                }
                maps.push(pw);
            }
            offsets.extend(off);
            gram.push(g);
            cluster_weight.push(total);
        }
        let mut out = ActiveMaps {
            terms,
            current: vec![Mat::zeros(9, coordinates); r],
            current_offset: vec![Matrix3::zeros(); r],
            activation: vec![0.0; terms - 1],
            rotations: vec![Matrix3::identity(); r],
            maps,
            offsets,
            gram,
            weight: cluster_weight,
        };
        out.set_activation(&vec![0.0; terms - 1])?;
        Ok(out)
    }

    pub fn num_modes(&self) -> usize {
        self.terms - 1
    }

    pub fn num_clusters(&self) -> usize {
        self.weight.len()
    }

    /// The constant part of the gradient, 2 Σ_d P_{d,0}ᵀ vec(I) (from ‖F‖²'s linear term).
    pub fn constant_gradient(&self) -> Vec<f64> {
        let kw = self.current[0].ncols();
        let mut out = vec![0.0; kw];
        for d in 0..self.num_clusters() {
            let p = &self.maps[d * self.terms];
            for s in 0..3 {
                let row = p.row(s + 3 * s);
                out.iter_mut()
                    .zip(row.iter())
                    .for_each(|(o, v)| *o += 2.0 * v);
            }
        }
        out
    }

    /// Sets the activation a (m_a numbers) of the coming step: P_d(a), c_d(a).
    pub fn set_activation(&mut self, a: &[f64]) -> Result<()> {
        if a.len() != self.terms - 1 || a.iter().any(|x| !x.is_finite()) {
            return Err(Error::param(
                "activation",
                format!("expected {} finite numbers", self.terms - 1),
            ));
        }
        self.activation.copy_from_slice(a);
        for d in 0..self.num_clusters() {
            let base = d * self.terms;
            let cur = &mut self.current[d];
            cur.copy_from(&self.maps[base]);
            let mut off = self.offsets[base];
            for (i, &ai) in a.iter().enumerate() {
                if ai != 0.0 {
                    *cur += faer::Scale(ai) * &self.maps[base + i + 1];
                    off += ai * self.offsets[base + i + 1];
                }
            }
            self.current_offset[d] = off;
        }
        Ok(())
    }

    pub fn activation(&self) -> &[f64] {
        &self.activation
    }

    /// C_d = c_d(a) + P_d(a) w.
    fn fit_matrix(&self, d: usize, w: &[f64]) -> Matrix3<f64> {
        let mut c = self.current_offset[d];
        let p = &self.current[d];
        for row in 0..9 {
            let v: f64 = p.row(row).iter().zip(w).map(|(a, b)| a * b).sum();
            c[(row % 3, row / 3)] += v;
        }
        c
    }

    /// Local step: R_d = polar(C_d), warm-started from the last ones.
    pub fn fit_rotations(&mut self, w: &[f64]) -> Result<()> {
        for d in 0..self.num_clusters() {
            let c = self.fit_matrix(d, w);
            self.rotations[d] = polar_rotation_near(&c, &self.rotations[d]).ok_or_else(|| {
                Error::Solver(format!("active cluster {d}: the fit matrix is not finite"))
            })?;
        }
        Ok(())
    }

    /// The rotations' share of the global right-hand side, 2 Σ_d P_d(a)ᵀ vec(R_d), into `out`.
    pub fn rotation_load(&self, out: &mut [f64]) {
        out.fill(0.0);
        for (d, rot) in self.rotations.iter().enumerate() {
            let p = &self.current[d];
            for row in 0..9 {
                let r = 2.0 * rot[(row % 3, row / 3)];
                out.iter_mut()
                    .zip(p.row(row).iter())
                    .for_each(|(o, v)| *o += r * v);
            }
        }
    }

    /// E_a without its quadratic part ½wᵀL_γw (which the caller's Laplacian holds):
    /// 3W + 2 tr(Σ_d P_{d,0} w) − 2 Σ_d Σσ(C_d) + Σ_d ãᵀ Gram_d ã with ã = (1, a).
    pub fn energy_without_quadratic(&self, w: &[f64]) -> Result<f64> {
        let mut e = 0.0;
        let mut at = vec![1.0];
        at.extend_from_slice(&self.activation);
        for d in 0..self.num_clusters() {
            let p0 = &self.maps[d * self.terms];
            let tr: f64 = (0..3)
                .map(|s| p0.row(4 * s).iter().zip(w).map(|(a, b)| a * b).sum::<f64>())
                .sum();
            let c = self.fit_matrix(d, w);
            let svd = signed_svd(&c).ok_or_else(|| {
                Error::Solver(format!("active cluster {d}: the fit matrix is not finite"))
            })?;
            let g = &self.gram[d];
            let mut yy = 0.0;
            for i in 0..self.terms {
                for j in 0..self.terms {
                    yy += at[i] * g[(i, j)] * at[j];
                }
            }
            e += 3.0 * self.weight[d] + 2.0 * tr - 2.0 * svd.sigma.sum() + yy;
        }
        Ok(e)
    }

    /// The current rotations (for tests and state).
    pub fn rotations(&self) -> &[Matrix3<f64>] {
        &self.rotations
    }

    pub fn set_rotations(&mut self, r: &[Matrix3<f64>]) {
        self.rotations.copy_from_slice(r);
    }
}

/// The rotations' Hessian term −UᵀKU: U (3r × 3n) and the K_d.
pub type RotationHessian = (Mat<f64>, Vec<Matrix3<f64>>);

/// Per-tet deformation gradients, and per active cluster its fit matrix Σ w F Yᵀ and the
/// rotation fitted to it.
struct Fitted {
    gradients: Vec<Matrix3<f64>>,
    fits: Vec<Matrix3<f64>>,
    rotations: Vec<Matrix3<f64>>,
}

/// The active energy evaluated tet by tet on full positions (the full-space reference): the
/// same E_a, its gradient at the optimal rotations, and the Gauss–Newton Hessian 2w_t(∇N_a·∇N_b)I
/// (the rotations' own derivative left out: each is a mean over a whole cluster, so it moves
/// little with one vertex), which is constant.
#[derive(Clone)]
pub struct TetActive {
    tets: Vec<[u32; 4]>,
    /// The simulation's own element geometry (shape gradients).
    geometry: Arc<ElementGeometry>,
    weight: Vec<f64>,
    of_tet: Vec<u32>,
    /// ∇D_i per tet (tet-major, m_a per tet).
    mode_grads: Vec<Matrix3<f64>>,
    modes: usize,
    /// Y_t(a) of the current step.
    targets: Vec<Matrix3<f64>>,
    rotations: Vec<Matrix3<f64>>,
    signal: crate::actuation::Signal,
    activation: Vec<f64>,
}

impl TetActive {
    pub fn new(
        mesh: &TetMesh,
        geom: &Arc<ElementGeometry>,
        actuation: &crate::actuation::Actuation,
    ) -> Result<Self> {
        let (n, nt) = (mesh.num_vertices(), mesh.num_tets());
        actuation.validate(n, nt)?;
        let d = &actuation.modes;
        let m = d.ncols();
        let mut mode_grads = Vec::with_capacity(nt * m);
        for t in 0..nt {
            for i in 0..m {
                let mut g = Matrix3::zeros();
                for (c, &v) in mesh.tets[t].iter().enumerate() {
                    let v = v as usize;
                    let dv = Vector3::new(d[(3 * v, i)], d[(3 * v + 1, i)], d[(3 * v + 2, i)]);
                    g += dv * geom.grads[t][c].transpose();
                }
                mode_grads.push(g);
            }
        }
        Ok(TetActive {
            tets: mesh.tets.clone(),
            geometry: geom.clone(),
            weight: (0..nt)
                .map(|t| actuation.stiffness[t] * geom.volume[t])
                .collect(),
            of_tet: actuation.clusters.of_tet.clone(),
            mode_grads,
            modes: m,
            targets: vec![Matrix3::identity(); nt],
            rotations: vec![Matrix3::identity(); actuation.clusters.count],
            signal: actuation.signal.clone(),
            activation: vec![0.0; m],
        })
    }

    /// Sets the targets Y_t for the activation at time t.
    pub fn set_time(&mut self, t: f64) {
        self.signal.eval_into(t, &mut self.activation);
        let m = self.modes;
        for (k, y) in self.targets.iter_mut().enumerate() {
            *y = Matrix3::identity();
            for i in 0..m {
                *y += self.activation[i] * self.mode_grads[k * m + i];
            }
        }
    }

    pub fn set_signal(&mut self, signal: crate::actuation::Signal) {
        self.signal = signal;
    }

    pub fn activation(&self) -> &[f64] {
        &self.activation
    }

    /// The per-tet F at positions x (flat 3n), the clusters' fit matrices and their rotations,
    /// warm-started from the last stored ones.
    fn fit(&self, x: &[f64]) -> Result<Fitted> {
        let corner = |v: u32| {
            let v = v as usize;
            Vector3::new(x[3 * v], x[3 * v + 1], x[3 * v + 2])
        };
        let fs: Vec<Matrix3<f64>> = (0..self.tets.len())
            .map(|t| {
                self.geometry
                    .deformation_gradient(t, &self.tets[t].map(corner))
            })
            .collect();
        let mut fits = vec![Matrix3::zeros(); self.rotations.len()];
        for (t, f) in fs.iter().enumerate() {
            fits[self.of_tet[t] as usize] += self.weight[t] * f * self.targets[t].transpose();
        }
        let rotations = fits
            .iter()
            .enumerate()
            .map(|(d, c)| {
                polar_rotation_near(c, &self.rotations[d]).ok_or_else(|| {
                    Error::Solver(format!("active cluster {d}: the fit matrix is not finite"))
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Fitted {
            gradients: fs,
            fits,
            rotations,
        })
    }

    /// E_a at positions x.
    pub fn energy(&self, x: &[f64]) -> Result<f64> {
        let Fitted {
            gradients: fs,
            rotations,
            ..
        } = self.fit(x)?;
        Ok(fs
            .iter()
            .enumerate()
            .map(|(t, f)| {
                let r = rotations[self.of_tet[t] as usize];
                self.weight[t] * (f - r * self.targets[t]).norm_squared()
            })
            .sum())
    }

    /// Adds each tet's gradient 2w(F − R Y)∇N_a (12 numbers, corner-major) to `grads`.
    pub fn add_element_gradients(
        &mut self,
        x: &[f64],
        grads: &mut [crate::linalg::assembly::ElementVector],
    ) -> Result<()> {
        let Fitted {
            gradients: fs,
            rotations,
            ..
        } = self.fit(x)?;
        self.rotations = rotations;
        for (t, f) in fs.iter().enumerate() {
            let r = self.rotations[self.of_tet[t] as usize];
            let p = 2.0 * self.weight[t] * (f - r * self.targets[t]);
            for c in 0..4 {
                let fa = p * self.geometry.grads[t][c];
                for d in 0..3 {
                    grads[t][3 * c + d] += fa[d];
                }
            }
        }
        Ok(())
    }

    /// The rotations' part of the exact Hessian, which the constant Gauss–Newton one leaves out:
    /// ∇²E_a = 2L_γ − Σ_d U_dᵀ K_d U_d with, per active cluster (C = R S its polar
    /// decomposition), U_d x = Σ_t w_t Σ_a (Y_t∇N_a) × (Rᵀ x_a) (the skew part of RᵀdC) and
    /// K_d = 2(tr S · I − S)⁻¹ — from d²(Σσ(C)) = uᵀ(tr S · I − S)⁻¹u. Returns U (3r × 3n, dense
    /// rows over all vertices) and the K_d, at positions x; None where a cluster is inverted
    /// (tr S · I − S not positive definite), where Gauss–Newton is all there is.
    pub fn rotation_hessian(&self, x: &[f64]) -> Result<Option<RotationHessian>> {
        let Fitted {
            fits, rotations, ..
        } = self.fit(x)?;
        let r = rotations.len();
        let n3 = x.len();
        let mut ks = Vec::with_capacity(r);
        for (d, c) in fits.iter().enumerate() {
            let s = rotations[d].transpose() * c;
            let s = 0.5 * (s + s.transpose());
            let m = Matrix3::identity() * s.trace() - s;
            let Some(chol) = m.cholesky() else {
                return Ok(None);
            };
            ks.push(2.0 * chol.inverse());
        }
        let mut u = Mat::<f64>::zeros(3 * r, n3);
        for t in 0..self.tets.len() {
            let d = self.of_tet[t] as usize;
            let rt = rotations[d].transpose();
            for (c, &v) in self.tets[t].iter().enumerate() {
                let g = self.weight[t] * (self.targets[t] * self.geometry.grads[t][c]);
                // [g]× Rᵀ: row i of u gains (g × (Rᵀ x_v))_i.
                let block = g.cross_matrix() * rt;
                let v = v as usize;
                for i in 0..3 {
                    for j in 0..3 {
                        u[(3 * d + i, 3 * v + j)] += block[(i, j)];
                    }
                }
            }
        }
        Ok(Some((u, ks)))
    }

    /// The constant Gauss–Newton element Hessians 2w(∇N_a·∇N_b) I.
    pub fn element_hessians(&self) -> Vec<crate::linalg::assembly::ElementMatrix> {
        (0..self.tets.len())
            .map(|t| {
                let mut k = crate::linalg::assembly::ElementMatrix::zeros();
                let g = &self.geometry.grads[t];
                for a in 0..4 {
                    for b in 0..4 {
                        let v = 2.0 * self.weight[t] * g[a].dot(&g[b]);
                        for d in 0..3 {
                            k[(3 * a + d, 3 * b + d)] = v;
                        }
                    }
                }
                k
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::operators::arap_laplacian;
    use crate::mesh::generate::box_mesh;
    use crate::rng::SplitMix64;
    use crate::subspace::DenseBasis;

    /// The brute-force energy: per tet F_t from the full displacement, Y_t from the modes, R_d
    /// the polar rotation of the cluster's Σ w F Yᵀ.
    fn brute_energy(
        mesh: &TetMesh,
        geom: &ElementGeometry,
        u: &[f64],
        modes: &Mat<f64>,
        a: &[f64],
        weight: &[f64],
        clusters: &Clusters,
    ) -> (f64, Vec<Matrix3<f64>>) {
        let grad = |t: usize, f: &dyn Fn(usize, usize) -> f64| {
            let mut m = Matrix3::zeros();
            for c in 0..4 {
                let v = mesh.tets[t][c] as usize;
                let dv = Vector3::new(f(v, 0), f(v, 1), f(v, 2));
                m += dv * geom.grads[t][c].transpose();
            }
            m
        };
        let nt = mesh.num_tets();
        let fs: Vec<Matrix3<f64>> = (0..nt)
            .map(|t| Matrix3::identity() + grad(t, &|v, d| u[3 * v + d]))
            .collect();
        let ys: Vec<Matrix3<f64>> = (0..nt)
            .map(|t| {
                let mut y = Matrix3::identity();
                for (i, ai) in a.iter().enumerate() {
                    y += *ai * grad(t, &|v, d| modes[(3 * v + d, i)]);
                }
                y
            })
            .collect();
        let mut fits = vec![Matrix3::zeros(); clusters.count];
        for t in 0..nt {
            fits[clusters.of_tet[t] as usize] += weight[t] * fs[t] * ys[t].transpose();
        }
        let rots: Vec<Matrix3<f64>> = fits
            .iter()
            .map(|c| polar_rotation_near(c, &Matrix3::identity()).unwrap())
            .collect();
        let e = (0..nt)
            .map(|t| weight[t] * (fs[t] - rots[clusters.of_tet[t] as usize] * ys[t]).norm_squared())
            .sum();
        (e, fits)
    }

    #[test]
    fn reduced_active_energy_matches_per_tet_evaluation_and_its_gradient_matches_finite_differences()
     {
        let mesh = box_mesh([1.0, 0.4, 0.3], [4, 2, 2]).unwrap();
        let geom = ElementGeometry::new(&mesh).unwrap();
        let (n, nt) = (mesh.num_vertices(), mesh.num_tets());
        let mut rng = SplitMix64(7);
        // The full basis (B = I): z is the displacement, so every term is checked unreduced.
        let basis = DenseBasis {
            columns: Mat::<f64>::identity(3 * n, 3 * n),
        };
        let modes = Mat::<f64>::from_fn(3 * n, 2, |_, _| 0.1 * (rng.next_f64() - 0.5));
        let weight: Vec<f64> = (0..nt)
            .map(|t| geom.volume[t] * (1.0 + rng.next_f64()))
            .collect();
        let clusters = Clusters {
            of_tet: (0..nt).map(|t| (t % 3) as u32).collect(),
            count: 3,
        };
        let k = 3 * n;
        let ident = |a: &[f64], b: &mut [f64]| b.copy_from_slice(a);
        let mut maps =
            ActiveMaps::new(&mesh, &geom, &basis, &modes, &weight, &clusters, k, &ident).unwrap();
        let a = [0.7, -0.4];
        maps.set_activation(&a).unwrap();
        // A large, rotated deformation: u = (R − I) X + noise.
        let rot = nalgebra::Rotation3::from_euler_angles(0.9, -0.5, 1.3).into_inner();
        let z: Vec<f64> = (0..k)
            .map(|i| {
                let v = mesh.vertices[i / 3];
                let x = Vector3::new(v[0], v[1], v[2]);
                (rot * x - x)[i % 3] + 0.05 * (rng.next_f64() - 0.5)
            })
            .collect();
        let (e_brute, fits) = brute_energy(&mesh, &geom, &z, &modes, &a, &weight, &clusters);
        for (d, fit) in fits.iter().enumerate() {
            let err = (maps.fit_matrix(d, &z) - fit).norm() / fit.norm();
            assert!(err < 1e-12, "cluster {d}: fit matrix off by {err:e}");
        }
        // E_a = ½zᵀL_γz + the rest.
        let lap = arap_laplacian(
            &mesh,
            &Arc::new(geom.clone()),
            &weight_as_mu(&weight, &geom),
        );
        let lz = apply_vertex_operator(&lap, &z);
        let quad = 0.5 * z.iter().zip(&lz).map(|(a, b)| a * b).sum::<f64>();
        let e = quad + maps.energy_without_quadratic(&z).unwrap();
        assert!(
            ((e - e_brute) / e_brute).abs() < 1e-11,
            "reduced {e} vs per-tet {e_brute}"
        );
        // Gradient at the optimal rotations: L_γ z + 2P₀ᵀvec(I) − 2Σ P_d(a)ᵀvec(R_d).
        maps.fit_rotations(&z).unwrap();
        let mut load = vec![0.0; k];
        maps.rotation_load(&mut load);
        let cg = maps.constant_gradient();
        let grad: Vec<f64> = (0..k).map(|i| lz[i] + cg[i] - load[i]).collect();
        let h = 1e-6;
        let mut worst = 0.0f64;
        let scale = grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
        for i in (0..k).step_by(5) {
            let mut zp = z.clone();
            zp[i] += h;
            let mut zm = z.clone();
            zm[i] -= h;
            let ep = brute_energy(&mesh, &geom, &zp, &modes, &a, &weight, &clusters).0;
            let em = brute_energy(&mesh, &geom, &zm, &modes, &a, &weight, &clusters).0;
            worst = worst.max(((ep - em) / (2.0 * h) - grad[i]).abs());
        }
        assert!(
            worst < 1e-6 * scale,
            "gradient off by {worst:e} (scale {scale:e})"
        );
    }

    #[test]
    fn the_exact_active_hessian_matches_finite_differences_of_the_gradient() {
        use crate::actuation::{Actuation, Signal, Sinusoid};
        let mesh = box_mesh([1.0, 0.4, 0.3], [3, 2, 2]).unwrap();
        let geom = ElementGeometry::new(&mesh).unwrap();
        let (n, nt) = (mesh.num_vertices(), mesh.num_tets());
        let mut rng = SplitMix64(11);
        let modes = Mat::<f64>::from_fn(3 * n, 2, |_, _| 0.2 * (rng.next_f64() - 0.5));
        let actuation = Actuation {
            modes,
            stiffness: vec![1e4; nt],
            clusters: Clusters {
                of_tet: (0..nt).map(|t| (t % 2) as u32).collect(),
                count: 2,
            },
            signal: Signal::single(vec![
                Sinusoid {
                    amplitude: 0.8,
                    period: 1.0,
                    phase: 0.1,
                },
                Sinusoid {
                    amplitude: -0.5,
                    period: 1.0,
                    phase: 0.2,
                },
            ]),
        };
        let mut active = TetActive::new(&mesh, &Arc::new(geom.clone()), &actuation).unwrap();
        active.set_time(0.3);
        let rot = nalgebra::Rotation3::from_euler_angles(0.4, 1.1, -0.7).into_inner();
        let x: Vec<f64> = (0..3 * n)
            .map(|i| {
                let v = mesh.vertices[i / 3];
                (rot * Vector3::new(v[0], v[1], v[2]))[i % 3] + 0.03 * (rng.next_f64() - 0.5)
            })
            .collect();
        let gradient = |x: &[f64]| {
            let mut a = active.clone();
            let mut g = vec![crate::linalg::assembly::ElementVector::zeros(); nt];
            a.add_element_gradients(x, &mut g).unwrap();
            let mut out = vec![0.0; 3 * n];
            for (t, gt) in g.iter().enumerate() {
                for (c, &v) in mesh.tets[t].iter().enumerate() {
                    for d in 0..3 {
                        out[3 * v as usize + d] += gt[3 * c + d];
                    }
                }
            }
            out
        };
        let v: Vec<f64> = (0..3 * n).map(|_| rng.next_f64() - 0.5).collect();
        let h = 1e-6;
        let xp: Vec<f64> = x.iter().zip(&v).map(|(a, b)| a + h * b).collect();
        let xm: Vec<f64> = x.iter().zip(&v).map(|(a, b)| a - h * b).collect();
        let fd: Vec<f64> = gradient(&xp)
            .iter()
            .zip(gradient(&xm))
            .map(|(p, m)| (p - m) / (2.0 * h))
            .collect();
        // Gauss–Newton part.
        let mut hv = vec![0.0; 3 * n];
        for (t, k) in active.element_hessians().iter().enumerate() {
            for a in 0..12 {
                for b in 0..12 {
                    let (va, vb) = (mesh.tets[t][a / 3] as usize, mesh.tets[t][b / 3] as usize);
                    hv[3 * va + a % 3] += k[(a, b)] * v[3 * vb + b % 3];
                }
            }
        }
        let gn_err = hv
            .iter()
            .zip(&fd)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let (u, ks) = active.rotation_hessian(&x).unwrap().expect("not inverted");
        let uv = &u * faer::ColRef::from_slice(&v);
        for (d, k) in ks.iter().enumerate() {
            let kuv = k * Vector3::new(uv[3 * d], uv[3 * d + 1], uv[3 * d + 2]);
            for j in 0..3 * n {
                hv[j] -= (0..3).map(|i| u[(3 * d + i, j)] * kuv[i]).sum::<f64>();
            }
        }
        let scale = fd.iter().fold(0.0f64, |m, a| m.max(a.abs()));
        let err = hv
            .iter()
            .zip(&fd)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            err < 1e-6 * scale,
            "exact Hessian off by {err:e} of {scale:e}"
        );
        assert!(
            gn_err > 1e3 * err,
            "Gauss–Newton alone should be off ({gn_err:e})"
        );
    }

    /// arap_laplacian weights 2Vμ; w_t = γV, so μ = w / V.
    fn weight_as_mu(weight: &[f64], geom: &ElementGeometry) -> Vec<f64> {
        weight
            .iter()
            .zip(&geom.volume)
            .map(|(w, v)| w / v)
            .collect()
    }

    fn apply_vertex_operator(l: &faer::sparse::SparseColMat<usize, f64>, z: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; z.len()];
        for col in 0..l.ncols() {
            for (row, val) in l.row_idx_of_col(col).zip(l.val_of_col(col)) {
                for d in 0..3 {
                    out[3 * row + d] += val * z[3 * col + d];
                }
            }
        }
        out
    }
}
