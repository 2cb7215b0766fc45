//! The reduced integrator: position-form implicit Euler in a linear subspace u = B z,
//!
//!   z_{n+1} = argmin ½h⁻²‖z − y‖²_{M_r} + ½αh⁻¹‖z − z_n‖²_{M_r} + E_c(z) − f_rᵀz,  y = z_n + h ż_n,
//!
//! with the clustered ARAP energy E_c(z) = Σ_c min_{R_c} Σ_{t∈c} V_t μ_t ‖F_t(z) − R_c‖², solved
//! by local-global iterations (Fast Complementary Dynamics, Benchekroun et al. 2023, made
//! general over any [`Subspace`]).
//!
//! Precomputed once: M_r = Bᵀ(M⊗I)B, the ARAP Laplacian L_r = Bᵀ(L⊗I)B, the map S (9r × k) from
//! z to the clusters' stiffness-weighted mean deformation gradients vec(F̄_c − I), and a dense
//! Cholesky of A = (1/h² + α/h) M_r + L_r. The global right-hand side depends on the rotations
//! only through Sᵀ(2W)vec(R). For a dense S the product P = A⁻¹Sᵀ(2W) (k × 9r) is formed once,
//! so a global step is one k × 9r product; for a skinning basis, whose S is Kronecker-structured
//! (see [`GradientMap`]), the structured Sᵀ and an explicit A⁻¹ (k × k) are cheaper. Per
//! iteration: global z = A⁻¹(b + Sᵀ(2W)vec(R − I)), local F̄ = I + S z and R_c = polar(F̄_c).
//! Nothing in a step touches the mesh: its cost is O(k² + k·r).
//!
//! With R_c fixed the energy is quadratic, and min over R_c of Σ_t V_tμ_t‖F_t − R_c‖² is attained at
//! the polar rotation of F̄_c (the V μ-weighted mean), so each iteration decreases the objective.
//! The energy itself is also reduced: E_c(z) = ½zᵀL_r z + 2 Σ_c W_c (tr F̄_c − Σσ(F̄_c)) with
//! W_c = Σ_{t∈c} V_tμ_t and σ the signed singular values.
//!
//! **Rigs (complementary dynamics).** With a rig the displacement is u = J p + B z: the rig part
//! J p is prescribed (p(t) from the animation), B z is the secondary motion. The objective above
//! is the same in the full u, so the rig enters through three precomputed couplings: the
//! inertial BᵀMJ (k × 12b), the ARAP BᵀLJ (k × 12b) and the rig's gradient map S_J (9r × 12b,
//! Kronecker-structured like a skinning basis, since J is one). Per step they add
//! −BᵀMJ[h⁻²(p_{n+1} − p_n − h ṗ_n) + αh⁻¹(p_{n+1} − p_n)] − BᵀLJ p_{n+1} to the right-hand side
//! and the constant S_J p_{n+1} to every cluster's gradient — O(k·b + r·b) work, so a rigged
//! step costs what an unrigged one does. For a rig-orthogonal basis (JᵀMDB = 0) with D = I the
//! inertial coupling vanishes.

use super::SimConfig;
use super::anderson::Anderson;
use super::gradient_map::{Blocks, GradientMap};
use crate::cubature::Clusters;
use crate::error::{Error, Result};
use crate::fem::operators::{arap_laplacian, vertex_mass_operator};
use crate::fem::{ElementGeometry, Lame, mass};
use crate::linalg::small::{mul_seq, polar_rotation_near, range_inverse, signed_svd};

/// Relative eigenvalue of the reduced mass below which a direction counts as moving nothing
/// (amplitude below 1e-4 of the basis's strongest direction). Kept, such directions make the
/// solve ill-conditioned: their coordinates absorb roundoff that then shows in the motion.
const RANGE_TOL: f64 = 1e-8;
use crate::mesh::TetMesh;
use crate::rig::{Animation, Rig};
use crate::subspace::{SkinningBasis, Subspace};
use faer::sparse::SparseColMat;
use faer::{Accum, Mat, Par};
use nalgebra::Matrix3;
use rayon::prelude::*;
use std::sync::Arc;
use std::time::Instant;

/// What one reduced step did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ReducedStepStats {
    pub iterations: usize,
    pub converged: bool,
    /// ‖G(z) − z‖_M / ‖G(z)‖_M at the last iteration (for plain local-global: the relative
    /// change of the displacement between iterates, in the mass norm).
    pub relative_change: f64,
}

/// Seconds spent building each precomputed piece.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ReducedPrecompute {
    /// Directions of the basis that move no vertex (dependent columns), left out of the solve.
    pub dropped_directions: usize,
    pub gradient_map_s: f64,
    pub reduced_matrices_s: f64,
    pub factorization_s: f64,
}

pub struct ReducedSim {
    pub config: SimConfig,
    basis: Arc<dyn Subspace>,
    rest: Vec<f64>,
    clusters: usize,
    map: GradientMap,
    global: GlobalSolve,
    /// Per block of clusters: its gradients, weighted rotation residuals and partial Sᵀ sums.
    scratch: Vec<BlockScratch>,
    /// W_c = Σ_{t∈c} V_t μ_t.
    cluster_weight: Vec<f64>,
    /// The vertex mass operator (for projecting full velocities).
    mass_op: SparseColMat<usize, f64>,
    mass_r: Mat<f64>,
    laplacian_r: Mat<f64>,
    f_r: Vec<f64>,
    /// Reduced coordinates, velocities and the current cluster rotations (warm start).
    pub z: Vec<f64>,
    pub zdot: Vec<f64>,
    rotations: Vec<Matrix3<f64>>,
    rig: Option<RigCoupling>,
    pub time: f64,
    pub precompute: ReducedPrecompute,
}

/// The rig's couplings and state (see the module notes).
struct RigCoupling {
    jacobian: SkinningBasis,
    /// BᵀMJ and BᵀLJ (k × 12b); JᵀMJ and JᵀLJ (12b × 12b) for energies.
    mass_coupling: Mat<f64>,
    stiffness_coupling: Mat<f64>,
    rig_mass: Mat<f64>,
    rig_laplacian: Mat<f64>,
    map: GradientMap,
    /// Drives p: p_{n+1} = the coordinates of the pose at t_{n+1}.
    animation: Animation,
    /// S_J p_{n+1}: every cluster's gradient offset during the step (9r).
    offsets: Vec<f64>,
    p: Vec<f64>,
    p_dot: Vec<f64>,
}

/// How the global step maps y = (2W) vec(R − I) to z = z_b + A⁻¹ Sᵀ y (see the module notes).
enum GlobalSolve {
    /// Per block, P_b = A⁻¹ S_bᵀ (k × 9r_b): the block's partial is P_b y_b.
    Precomposed { p: Vec<Mat<f64>>, a_plus: Mat<f64> },
    /// Skinning: A = Â ⊗ I₃ (both M_r and L_r are), so A⁻¹ is Â⁻¹ (4m × 4m) applied to the
    /// 4m × 3 z layout; the block's partial is Ĉ_bᵀ Ŷ_b.
    Kronecker {
        a_hat_inv: Mat<f64>,
        m_hat: Mat<f64>,
    },
}

#[derive(Clone)]
struct BlockScratch {
    grads: Vec<f64>,
    y: Vec<f64>,
    partial: Vec<f64>,
}

impl ReducedSim {
    /// `lame` gives μ per tet (λ is not used by ARAP); `loads` is a flat 3n force added to
    /// gravity; `pinned` vertices must be fixed by the basis itself (B vanishes there), which is
    /// checked. With a `rig` the basis is the secondary motion on top of the rig's animation,
    /// which starts at its pose at t = 0 with the body at rest.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        mesh: &TetMesh,
        lame: &[Lame],
        density: &[f64],
        basis: Arc<dyn Subspace>,
        clusters: &Clusters,
        loads: Option<&[f64]>,
        pinned: Option<&[bool]>,
        rig: Option<&Rig>,
        config: SimConfig,
    ) -> Result<Self> {
        config.validate()?;
        let (n, nt, k) = (mesh.num_vertices(), mesh.num_tets(), basis.dim());
        if basis.num_vertices() != n {
            return Err(Error::param(
                "subspace",
                format!("basis has {} vertices, the mesh {n}", basis.num_vertices()),
            ));
        }
        if k == 0 {
            return Err(Error::param("subspace", "basis is empty"));
        }
        if lame.len() != nt || density.len() != nt || clusters.of_tet.len() != nt {
            return Err(Error::param(
                "reduced simulation",
                "materials, densities or clusters do not match the mesh",
            ));
        }
        if config.rayleigh_beta != 0.0 {
            return Err(Error::param(
                "solve.rayleigh_beta",
                "stiffness-proportional damping is not supported by the reduced integrator \
                 (use rayleigh_alpha)",
            ));
        }
        if let Some(i) = lame.iter().position(|l| !(l.mu.is_finite() && l.mu > 0.0)) {
            return Err(Error::param(
                format!("material of tet {i}"),
                format!("shear modulus must be positive, got {}", lame[i].mu),
            ));
        }
        if let Some(p) = pinned {
            check_pins(basis.as_ref(), p)?;
        }
        let geom = Arc::new(ElementGeometry::new(mesh)?);
        let mu: Vec<f64> = lame.iter().map(|l| l.mu).collect();

        let t0 = Instant::now();
        let stiffness_volume: Vec<f64> = (0..nt).map(|t| geom.volume[t] * mu[t]).collect();
        let avg = clusters.averaging_operator(&stiffness_volume)?;
        let r = avg.num_clusters();
        let map = GradientMap::new(mesh, &geom, basis.as_ref(), &avg);
        let rig_jacobian: Option<SkinningBasis> = rig.map(|r| r.jacobian(mesh));
        let rig_map = rig_jacobian
            .as_ref()
            .map(|j| GradientMap::new(mesh, &geom, j, &avg));
        let gradient_map_s = t0.elapsed().as_secs_f64();

        let t1 = Instant::now();
        let mass_op = vertex_mass_operator(mesh, &geom, density, config.mass);
        let mass_r = basis.project_vertex_operator(mass_op.as_ref());
        let laplacian = arap_laplacian(mesh, &geom, &mu);
        let laplacian_r = basis.project_vertex_operator(laplacian.as_ref());
        let rig = match (rig, rig_jacobian, rig_map) {
            (Some(rig), Some(jacobian), Some(map)) => {
                let p0 = rig.animation.coordinates_at(0.0)?;
                Some(RigCoupling {
                    mass_coupling: basis.project_cross(mass_op.as_ref(), &jacobian),
                    stiffness_coupling: basis.project_cross(laplacian.as_ref(), &jacobian),
                    rig_mass: jacobian.project_vertex_operator(mass_op.as_ref()),
                    rig_laplacian: jacobian.project_vertex_operator(laplacian.as_ref()),
                    map,
                    offsets: vec![0.0; 9 * r],
                    p_dot: vec![0.0; p0.len()],
                    p: p0,
                    animation: rig.animation.clone(),
                    jacobian,
                })
            }
            _ => None,
        };
        let vertex_mass = mass::lumped_vertex_masses(mesh, &geom, density);
        let f_ext = mass::external_forces(&vertex_mass, config.gravity, loads)?;
        let f_r = basis.apply_transpose(&f_ext);
        let reduced_matrices_s = t1.elapsed().as_secs_f64();

        let t2 = Instant::now();
        let h = config.dt;
        let inertia = 1.0 / (h * h) + config.rayleigh_alpha / h;
        let a = Mat::<f64>::from_fn(k, k, |i, j| inertia * mass_r[(i, j)] + laplacian_r[(i, j)]);
        let singular = || {
            Error::Solver(
                "the reduced system is singular: the basis vanishes on the mesh or is not finite"
                    .into(),
            )
        };
        let cluster_weight = avg.totals.clone();
        let (global, dropped) = match &map.blocks {
            Blocks::Dense { blocks } => {
                let (a_plus, dropped) =
                    range_inverse(a.as_ref(), mass_r.as_ref(), RANGE_TOL).ok_or_else(singular)?;
                let p = blocks
                    .iter()
                    .map(|sb| mul_seq(a_plus.as_ref(), sb.transpose()))
                    .collect();
                (GlobalSolve::Precomposed { p, a_plus }, dropped)
            }
            Blocks::Skinning { .. } => {
                // A = Â ⊗ I₃: Â[(a, b)] = A[(12(a/4) + 3(a%4), 12(b/4) + 3(b%4))].
                let m4 = k / 3;
                let at = |q: usize| 12 * (q / 4) + 3 * (q % 4);
                let a_hat = Mat::<f64>::from_fn(m4, m4, |i, j| a[(at(i), at(j))]);
                let m_hat = Mat::<f64>::from_fn(m4, m4, |i, j| mass_r[(at(i), at(j))]);
                let (a_hat_inv, dropped) = range_inverse(a_hat.as_ref(), m_hat.as_ref(), RANGE_TOL)
                    .ok_or_else(singular)?;
                (GlobalSolve::Kronecker { a_hat_inv, m_hat }, 3 * dropped)
            }
        };
        let scratch = map
            .ranges
            .iter()
            .map(|&(lo, hi)| {
                let nb = hi - lo;
                BlockScratch {
                    grads: vec![0.0; 9 * nb],
                    y: vec![0.0; 9 * nb],
                    partial: vec![0.0; k],
                }
            })
            .collect();
        let factorization_s = t2.elapsed().as_secs_f64();

        Ok(ReducedSim {
            config,
            basis,
            rest: mesh.vertices.iter().flatten().copied().collect(),
            clusters: r,
            map,
            global,
            scratch,
            cluster_weight,
            mass_op,
            mass_r,
            laplacian_r,
            f_r,
            z: vec![0.0; k],
            zdot: vec![0.0; k],
            rotations: vec![Matrix3::identity(); r],
            rig,
            time: 0.0,
            precompute: ReducedPrecompute {
                dropped_directions: dropped,
                gradient_map_s,
                reduced_matrices_s,
                factorization_s,
            },
        })
    }

    pub fn dim(&self) -> usize {
        self.z.len()
    }

    pub fn num_clusters(&self) -> usize {
        self.clusters
    }

    pub fn basis(&self) -> &Arc<dyn Subspace> {
        &self.basis
    }

    /// Sets the reduced velocity to the M-orthogonal projection of a full velocity field (flat
    /// 3n): ż = M_r⁻¹ Bᵀ M v, the subspace velocity closest in the kinetic-energy norm.
    pub fn set_velocity(&mut self, v: &[f64]) -> Result<()> {
        if v.len() != self.rest.len() || v.iter().any(|x| !x.is_finite()) {
            return Err(Error::param(
                "initial velocity",
                "must be finite, 3 per vertex",
            ));
        }
        let m = self.mass_op.as_ref();
        let mut mv = vec![0.0; v.len()];
        for col in 0..m.ncols() {
            for (row, val) in m.row_idx_of_col(col).zip(m.val_of_col(col)) {
                for d in 0..3 {
                    mv[3 * row + d] += val * v[3 * col + d];
                }
            }
        }
        let rhs = self.basis.apply_transpose(&mv);
        let (m_plus, _) = range_inverse(self.mass_r.as_ref(), self.mass_r.as_ref(), RANGE_TOL)
            .ok_or_else(|| Error::Solver("the reduced mass matrix vanishes".into()))?;
        let mut zdot = vec![0.0; rhs.len()];
        gemv_mat(&m_plus, &rhs, &mut zdot);
        self.zdot = zdot;
        Ok(())
    }

    /// One implicit Euler step by local-global iterations.
    pub fn step(&mut self) -> Result<ReducedStepStats> {
        // Run the whole step on a pool worker: the per-iteration parallel loops then split work
        // by stealing (the other worker joins if it is awake, else this one finishes alone)
        // instead of handing each iteration from an outside thread to the pool and waiting.
        if rayon::current_num_threads() > 1 && rayon::current_thread_index().is_none() {
            rayon::scope(|_| self.step_on_worker())
        } else {
            self.step_on_worker()
        }
    }

    fn step_on_worker(&mut self) -> Result<ReducedStepStats> {
        let k = self.dim();
        let h = self.config.dt;
        // Right-hand side of the global step without the rotation terms.
        let c1 = 1.0 / (h * h);
        let c2 = self.config.rayleigh_alpha / h;
        let target: Vec<f64> = (0..k)
            .map(|i| c1 * (self.z[i] + h * self.zdot[i]) + c2 * self.z[i])
            .collect();
        let mut rhs = vec![0.0; k];
        gemv_mat(&self.mass_r, &target, &mut rhs);
        rhs.iter_mut().zip(&self.f_r).for_each(|(b, f)| *b += f);
        let mut p_next = None;
        if let Some(rig) = &mut self.rig {
            let pn = rig.animation.coordinates_at(self.time + h)?;
            // Rig inertia and ARAP coupling, and the rig's share of every cluster gradient.
            let drive: Vec<f64> = (0..rig.p.len())
                .map(|i| {
                    let dp = pn[i] - rig.p[i];
                    c1 * (dp - h * rig.p_dot[i]) + c2 * dp
                })
                .collect();
            let mut tmp = vec![0.0; k];
            gemv_mat(&rig.mass_coupling, &drive, &mut tmp);
            rhs.iter_mut().zip(&tmp).for_each(|(b, t)| *b -= t);
            gemv_mat(&rig.stiffness_coupling, &pn, &mut tmp);
            rhs.iter_mut().zip(&tmp).for_each(|(b, t)| *b -= t);
            rig.map.apply(&pn, &mut rig.offsets);
            p_next = Some(pn);
        }
        let mut z_b = vec![0.0; k];
        self.apply_inverse(&rhs, &mut z_b);

        // Partials of the rotations carried over from the previous step (warm start).
        for (b, sc) in self.scratch.iter_mut().enumerate() {
            let (lo, hi) = self.map.ranges[b];
            weighted_residuals(
                &self.rotations[lo..hi],
                &self.cluster_weight[lo..],
                &mut sc.y,
            );
            block_partial(&self.map, &self.global, b, sc);
        }

        // x₀: the global step with the previous step's rotations (warm start; the inertial
        // prediction z_n + h ż_n saves 1–3 iterations on smooth motion, but on fast spins, where
        // neither start converges within the cap, it led to steps that gained energy). Then
        // iterate g = G(x) = global(local(x)) with Anderson extrapolation, safeguarded: an
        // extrapolated iterate whose fixed-point residual grew is replaced by the last plain
        // iterate.
        let mut x = vec![0.0; k];
        self.global_step(&z_b, &mut x);
        let mut stats = ReducedStepStats {
            iterations: 1,
            ..Default::default()
        };
        let mut z = x.clone();
        let mut aa = Anderson::new(self.config.anderson_depth, k);
        let mut g = vec![0.0; k];
        let mut last_plain: Option<(Vec<f64>, f64)> = None;
        let mut extrapolated = false;
        for it in 2..=self.config.max_newton_iters {
            self.local_step(&x)?;
            self.global_step(&z_b, &mut g);
            if g.iter().any(|v| !v.is_finite()) {
                return Err(Error::Solver(format!(
                    "reduced step at t = {:.6} produced a non-finite state",
                    self.time
                )));
            }
            let f: Vec<f64> = g.iter().zip(&x).map(|(a, b)| a - b).collect();
            let (res, size) = (self.mass_norm(&f), self.mass_norm(&g));
            stats.iterations = it;
            stats.relative_change = if size > 0.0 { res / size } else { 0.0 };
            z.copy_from_slice(&g);
            if res <= self.config.newton_tol * size {
                stats.converged = true;
                break;
            }
            if let Some((plain, prev_res)) = &last_plain
                && extrapolated
                && res > *prev_res
            {
                aa.reset();
                x = plain.clone();
                extrapolated = false;
                last_plain = None;
                continue;
            }
            let next = aa.next(&g, &f);
            extrapolated = next != g;
            last_plain = Some((g.clone(), res));
            x = next;
        }
        if self.config.max_newton_iters == 1 {
            let d: Vec<f64> = z.iter().zip(&self.z).map(|(a, b)| a - b).collect();
            stats.converged = self.mass_norm(&d) <= self.config.newton_tol * self.mass_norm(&z);
        }
        for i in 0..k {
            self.zdot[i] = (z[i] - self.z[i]) / h;
        }
        self.z = z;
        if let (Some(rig), Some(pn)) = (&mut self.rig, p_next) {
            for i in 0..rig.p.len() {
                rig.p_dot[i] = (pn[i] - rig.p[i]) / h;
            }
            rig.p = pn;
        }
        self.time += h;
        Ok(stats)
    }

    /// ‖v‖ in the reduced mass, i.e. ‖B v‖_M: blind to directions of a (nearly) dependent basis
    /// that move no vertex, so convergence is judged on motion, not on coordinates.
    fn mass_norm(&self, v: &[f64]) -> f64 {
        let k = v.len();
        let mut mv = vec![0.0; k];
        match &self.global {
            GlobalSolve::Precomposed { .. } => gemv_mat(&self.mass_r, v, &mut mv),
            GlobalSolve::Kronecker { m_hat, .. } => {
                let vm = faer::MatRef::from_row_major_slice(v, k / 3, 3);
                let o = faer::MatMut::from_row_major_slice_mut(&mut mv, k / 3, 3);
                faer::linalg::matmul::matmul(o, Accum::Replace, m_hat.as_ref(), vm, 1.0, Par::Seq);
            }
        }
        dot(v, &mv).max(0.0).sqrt()
    }

    /// out = A⁺ rhs.
    fn apply_inverse(&self, rhs: &[f64], out: &mut [f64]) {
        match &self.global {
            GlobalSolve::Precomposed { a_plus, .. } => gemv_mat(a_plus, rhs, out),
            GlobalSolve::Kronecker { a_hat_inv, .. } => {
                let k = rhs.len();
                let gm = faer::MatRef::from_row_major_slice(rhs, k / 3, 3);
                let o = faer::MatMut::from_row_major_slice_mut(out, k / 3, 3);
                faer::linalg::matmul::matmul(
                    o,
                    Accum::Replace,
                    a_hat_inv.as_ref(),
                    gm,
                    1.0,
                    Par::Seq,
                );
            }
        }
    }

    /// z = z_b + A⁺ Σ_b partial_b (the partials of the current rotations; precomposed partials
    /// already carry A⁺).
    fn global_step(&self, z_b: &[f64], z: &mut [f64]) {
        let k = z.len();
        let mut g = vec![0.0; k];
        for sc in &self.scratch {
            g.iter_mut().zip(&sc.partial).for_each(|(a, b)| *a += b);
        }
        match &self.global {
            GlobalSolve::Precomposed { .. } => z.copy_from_slice(&g),
            GlobalSolve::Kronecker { .. } => self.apply_inverse(&g, z),
        }
        z.iter_mut().zip(z_b).for_each(|(a, b)| *a += b);
    }

    /// Per block of clusters (in parallel when there are several): R_c = polar(I + S_c z), then
    /// the block's partial of the global right-hand side.
    fn local_step(&mut self, z: &[f64]) -> Result<()> {
        let (map, global, weights) = (&self.map, &self.global, &self.cluster_weight);
        let offsets = self.rig.as_ref().map(|r| r.offsets.as_slice());
        let work = |(b, (sc, rots)): (usize, (&mut BlockScratch, &mut [Matrix3<f64>]))| {
            map.apply_block(b, z, &mut sc.grads);
            let (lo, hi) = map.ranges[b];
            if let Some(off) = offsets {
                sc.grads
                    .iter_mut()
                    .zip(&off[9 * lo..9 * hi])
                    .for_each(|(g, o)| *g += o);
            }
            for (c, rot) in rots.iter_mut().enumerate() {
                let g = &sc.grads[9 * c..9 * c + 9];
                let f = Matrix3::from_column_slice(g) + Matrix3::identity();
                *rot = polar_rotation_near(&f, rot).ok_or_else(|| {
                    Error::Solver(format!(
                        "cluster {}: deformation gradient is not finite",
                        lo + c
                    ))
                })?;
            }
            weighted_residuals(rots, &weights[lo..], &mut sc.y);
            block_partial(map, global, b, sc);
            Ok::<(), Error>(())
        };
        let mut chunks: Vec<&mut [Matrix3<f64>]> = Vec::with_capacity(map.ranges.len());
        let mut rest = self.rotations.as_mut_slice();
        for &(lo, hi) in &map.ranges {
            let (head, tail) = rest.split_at_mut(hi - lo);
            chunks.push(head);
            rest = tail;
        }
        // Parallel only with blocks to share and threads to share them (a one-thread pool would
        // only add a hand-off per iteration); the result is the same either way.
        if self.scratch.len() > 1 && rayon::current_num_threads() > 1 {
            self.scratch
                .par_iter_mut()
                .zip(chunks)
                .enumerate()
                .try_for_each(work)
        } else {
            self.scratch
                .iter_mut()
                .zip(chunks)
                .enumerate()
                .try_for_each(work)
        }
    }

    /// Full-resolution positions x = X (+ J p) + B z into `out` (flat 3n), computed only on
    /// request.
    pub fn positions_into(&self, out: &mut [f64]) {
        self.basis.apply_into(&self.z, out);
        if let Some(rig) = &self.rig {
            let ur = rig.jacobian.apply(&rig.p);
            out.par_iter_mut()
                .zip(&self.rest)
                .zip(&ur)
                .for_each(|((x, x0), u)| *x += x0 + u);
        } else {
            out.par_iter_mut()
                .zip(&self.rest)
                .for_each(|(x, x0)| *x += x0);
        }
    }

    pub fn positions(&self) -> Vec<f64> {
        let mut x = vec![0.0; self.rest.len()];
        self.positions_into(&mut x);
        x
    }

    /// Full-resolution velocities (J ṗ +) B ż.
    pub fn velocities(&self) -> Vec<f64> {
        let mut v = self.basis.apply(&self.zdot);
        if let Some(rig) = &self.rig {
            add_into(&mut v, &rig.jacobian.apply(&rig.p_dot));
        }
        v
    }

    /// Displacement (J p +) B z: the whole motion, rig included.
    pub fn displacement(&self) -> Vec<f64> {
        let mut u = self.basis.apply(&self.z);
        if let Some(rig) = &self.rig {
            add_into(&mut u, &rig.jacobian.apply(&rig.p));
        }
        u
    }

    /// The secondary (complementary) motion B z alone.
    pub fn secondary_displacement(&self) -> Vec<f64> {
        self.basis.apply(&self.z)
    }

    /// Clustered ARAP energy of the current state, from reduced quantities only.
    pub fn elastic_energy(&self) -> Result<f64> {
        let mut grads = vec![0.0; 9 * self.clusters];
        self.map.apply(&self.z, &mut grads);
        let mut lz = vec![0.0; self.z.len()];
        gemv_mat(&self.laplacian_r, &self.z, &mut lz);
        let mut quad = 0.5 * dot(&self.z, &lz);
        if let Some(rig) = &self.rig {
            // ½ uᵀLu with u = Jp + Bz, and the rig's share of the cluster gradients.
            let mut rig_grads = vec![0.0; 9 * self.clusters];
            rig.map.apply(&rig.p, &mut rig_grads);
            add_into(&mut grads, &rig_grads);
            quad += dot(&self.z, &mul_vec(&rig.stiffness_coupling, &rig.p))
                + 0.5 * dot(&rig.p, &mul_vec(&rig.rig_laplacian, &rig.p));
        }
        let mut rot_part = 0.0;
        for c in 0..self.clusters {
            let f = Matrix3::from_column_slice(&grads[9 * c..9 * c + 9]) + Matrix3::identity();
            let svd = signed_svd(&f).ok_or_else(|| {
                Error::Solver(format!("cluster {c}: deformation gradient is not finite"))
            })?;
            rot_part += 2.0 * self.cluster_weight[c] * (f.trace() - svd.sigma.sum());
        }
        Ok(quad + rot_part)
    }

    /// Kinetic + elastic − work of the constant external force (conserved by exact dynamics
    /// without damping; implicit Euler may only dissipate it).
    pub fn total_energy(&self) -> Result<f64> {
        let mut kinetic = 0.5 * dot(&self.zdot, &mul_vec(&self.mass_r, &self.zdot));
        if let Some(rig) = &self.rig {
            kinetic += dot(&self.zdot, &mul_vec(&rig.mass_coupling, &rig.p_dot))
                + 0.5 * dot(&rig.p_dot, &mul_vec(&rig.rig_mass, &rig.p_dot));
        }
        Ok(kinetic + self.elastic_energy()? - dot(&self.f_r, &self.z))
    }

    /// ‖v‖²_{M_r} style reduced mass (for error norms on reduced quantities).
    pub fn reduced_mass(&self) -> &Mat<f64> {
        &self.mass_r
    }
}

fn gemv_mat(a: &Mat<f64>, x: &[f64], y: &mut [f64]) {
    faer::linalg::matmul::matmul(
        faer::ColMut::from_slice_mut(y),
        Accum::Replace,
        a.as_ref(),
        faer::ColRef::from_slice(x),
        1.0,
        Par::Seq,
    );
}

fn mul_vec(a: &Mat<f64>, x: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; a.nrows()];
    gemv_mat(a, x, &mut y);
    y
}

fn add_into(a: &mut [f64], b: &[f64]) {
    a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The basis must vanish at pinned vertices (pins live in the subspace).
fn check_pins(basis: &dyn Subspace, pinned: &[bool]) -> Result<()> {
    if pinned.len() != basis.num_vertices() {
        return Err(Error::param("pin", "one flag per vertex"));
    }
    let mut rows = vec![0.0; 3 * basis.dim()];
    let mut scale = 0.0f64;
    let mut worst = (0.0f64, 0usize);
    for i in 0..pinned.len() {
        basis.vertex_rows(i, &mut rows);
        let m = rows.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        scale = scale.max(m);
        if pinned[i] && m > worst.0 {
            worst = (m, i);
        }
    }
    if worst.0 > 1e-12 * scale {
        return Err(Error::param(
            "subspace",
            format!(
                "the basis moves pinned vertex {}: build it with the scene's pins",
                worst.1
            ),
        ));
    }
    Ok(())
}

/// y_c = 2 W_c vec(R_c − I) for a block's clusters.
fn weighted_residuals(rots: &[Matrix3<f64>], weights: &[f64], y: &mut [f64]) {
    for (c, rot) in rots.iter().enumerate() {
        let w = 2.0 * weights[c];
        let yc = &mut y[9 * c..9 * c + 9];
        yc.copy_from_slice(rot.as_slice());
        yc[0] -= 1.0;
        yc[4] -= 1.0;
        yc[8] -= 1.0;
        yc.iter_mut().for_each(|v| *v *= w);
    }
}

/// The block's contribution to the global step: P_b y_b, or Ĉ_bᵀ Ŷ_b for skinning.
fn block_partial(map: &GradientMap, global: &GlobalSolve, b: usize, sc: &mut BlockScratch) {
    match global {
        GlobalSolve::Precomposed { p, .. } => faer::linalg::matmul::matmul(
            faer::ColMut::from_slice_mut(&mut sc.partial),
            Accum::Replace,
            p[b].as_ref(),
            faer::ColRef::from_slice(&sc.y),
            1.0,
            Par::Seq,
        ),
        GlobalSolve::Kronecker { .. } => map.skinning_transpose_block(b, &sc.y, &mut sc.partial),
    }
}
