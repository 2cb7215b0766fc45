//! The reduced integrator: position-form implicit Euler in a linear subspace u = B z,
//!
//!   z_{n+1} = argmin ½h⁻²‖z − y‖²_{M_r} + ½αh⁻¹‖z − z_n‖²_{M_r} + E_c(z) − f_rᵀz,  y = z_n + h ż_n,
//!
//! with the clustered ARAP energy E_c(z) = Σ_c min_{R_c} Σ_{t∈c} V_t μ_t ‖F_t(z) − R_c‖², solved
//! by local-global iterations (Fast Complementary Dynamics, Benchekroun et al. 2023, made
//! general over any [`Subspace`]).
//!
//! Precomputed once: M_r = Bᵀ(M⊗I)B, the ARAP Laplacian L_r = Bᵀ(L⊗I)B, *modal coordinates*
//! w with z = T w, TᵀM_rT = I and TᵀA T = D diagonal for A = (1/h² + α/h) M_r + L_r (a k × k
//! generalized eigenproblem; for a skinning basis M_r = M̂ ⊗ I₃ and L_r = L̂ ⊗ I₃, so T acts on
//! the 4m weights alone), and the map S T (9r × k) from w to the clusters' stiffness-weighted
//! mean deformation gradients vec(F̄_c − I) (Kronecker-structured for skinning, see
//! [`GradientMap`]). Per iteration: global w = D⁻¹(b + (ST)ᵀ(2W)vec(R − I)), a division; local
//! F̄ = I + S T w and R_c = polar(F̄_c). In w the mass norm of the convergence test and of
//! Anderson's least squares is Euclidean, so an iteration does no O(k²) work: it costs
//! O(k·r), a step O(k² + k·r), and nothing in a step touches the mesh.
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
//!
//! **Linear cluster rotations** ([`super::rotation_field`], `cluster_rotations = "linear"`):
//! the maps then hold four rows per cluster (its mean gradient and first moments), the local
//! step fits a rotation varying linearly over each cluster, and its residuals enter the same
//! global step; M_r, L_r and the modal coordinates do not change.
//!
//! **Modal actuation** ([`crate::sim::active`]) adds the active energy: its quadratic part joins
//! L_r (the global matrix stays constant), its active clusters' rotations are fitted in the
//! local step beside the passive ones, and their load joins the global right-hand side.
//! **Contact** ([`crate::sim::contact`]) projects every global step's result out of the ground.

use super::SimConfig;
use super::active::ActiveMaps;
use super::anderson::Anderson;
use super::contact::{Contact, ReducedContact};
use super::gradient_map::{GradientMap, to_columns};
use super::input::{StepInput, check_vector};
use super::rotation_field::{self, ClusterFit, ClusterRotations, weighted_residual};
use crate::actuation::{Actuation, Signal};
use crate::cubature::Clusters;
use crate::error::{Error, Result};
use crate::fem::operators::{arap_laplacian, vertex_mass_operator};
use crate::fem::{ElementGeometry, Lame, mass};
use crate::linalg::dense::{gemv_seq, modal_coordinates};
use crate::linalg::small::{polar_rotation_near, signed_svd};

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

/// Fixed-point residuals below this fraction of ‖w‖ are roundoff: a step whose motion has
/// stopped (so that its own change is ~0) converges there instead of never.
const ROUNDOFF_FLOOR: f64 = 1e3 * f64::EPSILON;

/// The Newton finish refactors its Hessian when an iteration with the old one reduced the
/// residual by less than this factor.
const CHORD_RATE: f64 = 0.1;

/// The first local-global iteration at which a step may switch to Newton: Anderson's first
/// iterations are erratic, and most steps of most scenes converge by then.
const NEWTON_CHECK_FROM: usize = 8;

/// ‖w_{n+1} − w_n‖ in modal coordinates (the mass norm of the step's displacement change): the
/// scale the stopping test is relative to. Relative to ‖w‖ instead, a large steady sag stopped
/// early (its change is a small part of it) and motion near rest never converged.
fn step_change(next: &[f64], prev: &[f64]) -> f64 {
    next.iter()
        .zip(prev)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt()
}

/// What one reduced step did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ReducedStepStats {
    pub iterations: usize,
    pub converged: bool,
    /// ‖G(w) − w‖_M / ‖w_{n+1} − w_n‖_M at the last iteration: the fixed-point residual
    /// relative to the step's own change of the displacement (mass norm).
    pub relative_change: f64,
    /// Contact points below the ground at the last iteration (before their projection).
    pub contacts: usize,
    /// Of `iterations`, those taken by the Newton finish.
    pub newton_iterations: usize,
}

/// Seconds spent building each precomputed piece.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ReducedPrecompute {
    /// Directions of the basis that move no vertex (dependent columns), left out of the solve.
    pub dropped_directions: usize,
    pub gradient_map_s: f64,
    pub reduced_matrices_s: f64,
    /// The modal coordinates (a small generalized eigenproblem) and the map in them.
    pub factorization_s: f64,
}

#[derive(Clone)]
pub struct ReducedSim {
    pub config: SimConfig,
    basis: Arc<dyn Subspace>,
    rest: Vec<f64>,
    clusters: usize,
    /// S T: from modal coordinates to the cluster gradients.
    map: GradientMap,
    modal: Modal,
    /// Per block of clusters: its gradients, weighted rotation residuals and partial Sᵀ sums.
    scratch: Vec<BlockScratch>,
    /// W_c = Σ_{t∈c} V_t μ_t.
    cluster_weight: Vec<f64>,
    /// The vertex mass operator (for projecting full velocities).
    mass_op: SparseColMat<usize, f64>,
    mass_r: Mat<f64>,
    laplacian_r: Mat<f64>,
    /// Tᵀ f_r, f_r = Bᵀ f the constant load.
    f_w: Vec<f64>,
    /// Reduced coordinates and velocities (z = T w), and the current cluster rotations (warm
    /// start).
    z: Vec<f64>,
    zdot: Vec<f64>,
    w: Vec<f64>,
    w_dot: Vec<f64>,
    rotations: Vec<Matrix3<f64>>,
    /// With [`ClusterRotations::Linear`]: per cluster Ĉ⁺, Ĉ and the rotation gradient Θ (the
    /// columns θ_j, a warm start like the rotations); the maps then hold 4 rows per cluster.
    linear: Option<LinearRotations>,
    rig: Option<RigCoupling>,
    /// Modal actuation: the active energy's maps and the signal driving it.
    active: Option<ActiveState>,
    contact: Option<ReducedContact>,
    pub time: f64,
    pub precompute: ReducedPrecompute,
    /// Split a step's cluster work over the thread pool (off: one thread per simulation, for
    /// many simulations run side by side).
    parallel: bool,
    /// The state before the first step, for [`ReducedSim::reset`].
    initial: Option<ReducedState>,
}

/// A reduced simulation's state: modal coordinates and velocities, the clusters' rotations (the
/// warm start of the next step's local-global iteration) and the rig coordinates; everything
/// the next step reads, so that [`ReducedSim::set_state`] continues a run bit for bit.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReducedState {
    pub time: f64,
    /// Modal coordinates w (z = T w) and their velocity.
    pub modal: Vec<f64>,
    pub modal_velocity: Vec<f64>,
    /// One column-major 3 × 3 rotation per cluster.
    pub rotations: Vec<[f64; 9]>,
    /// Rig coordinates p_n and ṗ_n, when rigged.
    pub rig: Option<(Vec<f64>, Vec<f64>)>,
    /// The active clusters' rotations (column-major), when actuated.
    #[serde(default)]
    pub active_rotations: Vec<[f64; 9]>,
    /// With linear cluster rotations, each cluster's rotation gradient (column-major columns
    /// θ_j; empty otherwise, and read as zeros when empty).
    #[serde(default)]
    pub rotation_gradients: Vec<[f64; 9]>,
}

/// Modal actuation in the step (see [`crate::sim::active`]).
#[derive(Clone)]
struct ActiveState {
    maps: ActiveMaps,
    signal: Signal,
    /// 2 Σ_d P_{d,0}ᵀ vec(I): the constant part of the active gradient (modal coordinates).
    constant: Vec<f64>,
    /// 2 Σ_d P_d(a)ᵀ vec(R_d) for the current rotations.
    load: Vec<f64>,
    activation: Vec<f64>,
}

/// The rig's couplings and state (see the module notes).
#[derive(Clone)]
struct RigCoupling {
    jacobian: SkinningBasis,
    /// TᵀBᵀMJ and TᵀBᵀLJ (k' × 12b, modal rows); JᵀMJ and JᵀLJ (12b × 12b) for energies.
    mass_coupling_w: Mat<f64>,
    stiffness_coupling_w: Mat<f64>,
    rig_mass: Mat<f64>,
    rig_laplacian: Mat<f64>,
    /// S_J, reading p by columns.
    map: GradientMap,
    /// Drives p: p_{n+1} = the coordinates of the pose at t_{n+1}.
    animation: Animation,
    /// S_J p_{n+1}: every cluster's gradient offset during the step (9r).
    offsets: Vec<f64>,
    p: Vec<f64>,
    p_dot: Vec<f64>,
}

/// Modal coordinates z = T w (see the module notes). For a skinning basis T (4m × m') acts on
/// each of z's three columns (z is 4m × 3 row-major) and w is stored by columns (m' × 3
/// column-major), the layout the skinning kernels read; otherwise T is k × k' and w a vector.
#[derive(Clone)]
struct Modal {
    t: Mat<f64>,
    /// 1/d_i, d = diag(TᵀAT) > 0.
    inv_d: Vec<f64>,
    columns: usize,
}

impl Modal {
    fn dim(&self) -> usize {
        self.columns * self.t.ncols()
    }

    /// z = T w.
    fn to_coordinates(&self, w: &[f64], z: &mut [f64]) {
        faer::linalg::matmul::matmul(
            faer::MatMut::from_row_major_slice_mut(z, self.t.nrows(), self.columns),
            Accum::Replace,
            self.t.as_ref(),
            faer::MatRef::from_column_major_slice(w, self.t.ncols(), self.columns),
            1.0,
            Par::Seq,
        );
    }

    /// w = Tᵀ v for v in z's layout (a reduced load: Tᵀ Bᵀ f).
    fn project(&self, v: &[f64], w: &mut [f64]) {
        faer::linalg::matmul::matmul(
            faer::MatMut::from_column_major_slice_mut(w, self.t.ncols(), self.columns),
            Accum::Replace,
            self.t.transpose(),
            faer::MatRef::from_row_major_slice(v, self.t.nrows(), self.columns),
            1.0,
            Par::Seq,
        );
    }

    /// Tᵀ applied to every column of a k-row matrix.
    fn project_columns(&self, m: &Mat<f64>) -> Mat<f64> {
        let mut out = Mat::<f64>::zeros(self.dim(), m.ncols());
        let mut w = vec![0.0; self.dim()];
        for j in 0..m.ncols() {
            let col: Vec<f64> = m.col(j).iter().copied().collect();
            self.project(&col, &mut w);
            out.col_mut(j).iter_mut().zip(&w).for_each(|(o, v)| *o = *v);
        }
        out
    }

    /// v ← D⁻¹ v: the global solve.
    fn solve_in_place(&self, v: &mut [f64]) {
        for chunk in v.chunks_exact_mut(self.inv_d.len()) {
            chunk.iter_mut().zip(&self.inv_d).for_each(|(x, d)| *x *= d);
        }
    }
}

/// The clusters' linear rotation fields ([`super::rotation_field`]).
#[derive(Clone)]
struct LinearRotations {
    inverse_moment: Vec<[f64; 9]>,
    moment: Vec<[f64; 9]>,
    gradients: Vec<Matrix3<f64>>,
}

impl ReducedSim {
    /// Map rows per cluster: 1, or the mean and three moments.
    fn group(&self) -> usize {
        group_of(&self.linear)
    }
}

fn group_of(linear: &Option<LinearRotations>) -> usize {
    match linear {
        Some(_) => rotation_field::ROWS,
        None => 1,
    }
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
        actuation: Option<&Actuation>,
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
        if let Some(a) = actuation {
            a.validate(n, nt)?;
            if rig.is_some() {
                return Err(Error::param(
                    "actuation",
                    "a body is either rigged or actuated, not both",
                ));
            }
        }
        let geom = Arc::new(ElementGeometry::new(mesh)?);
        let mu: Vec<f64> = lame.iter().map(|l| l.mu).collect();
        // The active energy's quadratic part Σ γV‖∇u‖² joins the ARAP Laplacian: the global
        // matrix stays one constant matrix.
        let laplacian_weight: Vec<f64> = match actuation {
            Some(a) => mu.iter().zip(&a.stiffness).map(|(m, g)| m + g).collect(),
            None => mu.clone(),
        };

        let t0 = Instant::now();
        let stiffness_volume: Vec<f64> = (0..nt).map(|t| geom.volume[t] * mu[t]).collect();
        let avg = clusters.averaging_operator(&stiffness_volume)?;
        let r = avg.num_clusters();
        // With linear rotations the maps give each cluster's mean gradient and its first moments.
        let (rows, linear) = match config.cluster_rotations {
            ClusterRotations::Constant => (std::borrow::Cow::Borrowed(&avg), None),
            ClusterRotations::Linear => {
                let centroids: Vec<[f64; 3]> = (0..nt).map(|t| mesh.tet_centroid(t)).collect();
                let m = avg.with_first_moments(&centroids);
                let linear = LinearRotations {
                    inverse_moment: m.inverse_moment,
                    moment: m.moment,
                    gradients: vec![Matrix3::zeros(); r],
                };
                (std::borrow::Cow::Owned(m.rows), Some(linear))
            }
        };
        let map = GradientMap::new(mesh, &geom, basis.as_ref(), &rows);
        let rig_jacobian: Option<SkinningBasis> = rig.map(|r| r.jacobian(mesh));
        let rig_map = rig_jacobian
            .as_ref()
            .map(|j| GradientMap::new(mesh, &geom, j, &rows));
        let gradient_map_s = t0.elapsed().as_secs_f64();

        let t1 = Instant::now();
        let mass_op = vertex_mass_operator(mesh, &geom, density, config.mass);
        let mass_r = basis.project_vertex_operator(mass_op.as_ref());
        let laplacian = arap_laplacian(mesh, &geom, &laplacian_weight);
        let laplacian_r = basis.project_vertex_operator(laplacian.as_ref());
        let couplings = rig_jacobian.as_ref().map(|j| {
            (
                basis.project_cross(mass_op.as_ref(), j),
                basis.project_cross(laplacian.as_ref(), j),
            )
        });
        let vertex_mass = mass::lumped_vertex_masses(mesh, &geom, density);
        let f_ext = mass::external_forces(&vertex_mass, config.gravity, loads)?;
        let f_r = basis.apply_transpose(&f_ext);
        let reduced_matrices_s = t1.elapsed().as_secs_f64();

        let t2 = Instant::now();
        let h = config.dt;
        let inertia = 1.0 / (h * h) + config.rayleigh_alpha / h;
        let singular = || {
            Error::Solver(
                "the reduced system is singular: the basis vanishes on the mesh or is not finite"
                    .into(),
            )
        };
        // For skinning, M_r = M̂ ⊗ I₃ and L_r = L̂ ⊗ I₃ with M̂[(a, b)] =
        // M_r[(12(a/4) + 3(a%4), 12(b/4) + 3(b%4))]: the eigenproblem is 4m × 4m.
        let columns = if map.is_skinning() { 3 } else { 1 };
        let at = |q: usize| {
            if columns == 3 {
                12 * (q / 4) + 3 * (q % 4)
            } else {
                q
            }
        };
        let kh = k / columns;
        let m_hat = Mat::<f64>::from_fn(kh, kh, |i, j| mass_r[(at(i), at(j))]);
        let a_hat = Mat::<f64>::from_fn(kh, kh, |i, j| {
            inertia * m_hat[(i, j)] + laplacian_r[(at(i), at(j))]
        });
        let (t, d) =
            modal_coordinates(a_hat.as_ref(), m_hat.as_ref(), RANGE_TOL).ok_or_else(singular)?;
        let modal = Modal {
            inv_d: d.iter().map(|v| 1.0 / v).collect(),
            t,
            columns,
        };
        let map = map.in_coordinates(modal.t.as_ref());
        let dropped = k - modal.dim();
        let mut f_w = vec![0.0; modal.dim()];
        modal.project(&f_r, &mut f_w);
        let rig = match (rig, rig_jacobian, rig_map, couplings) {
            (Some(rig), Some(jacobian), Some(map), Some((mass_coupling, stiffness_coupling))) => {
                let p0 = rig.animation.coordinates_at(0.0)?;
                Some(RigCoupling {
                    mass_coupling_w: modal.project_columns(&mass_coupling),
                    stiffness_coupling_w: modal.project_columns(&stiffness_coupling),
                    rig_mass: jacobian.project_vertex_operator(mass_op.as_ref()),
                    rig_laplacian: jacobian.project_vertex_operator(laplacian.as_ref()),
                    map,
                    offsets: vec![0.0; 9 * r * group_of(&linear)],
                    p_dot: rig.animation.initial_velocity(h)?,
                    p: p0,
                    animation: rig.animation.clone(),
                    jacobian,
                })
            }
            _ => None,
        };
        let active = match actuation {
            Some(a) => {
                let weight: Vec<f64> = (0..nt).map(|t| a.stiffness[t] * geom.volume[t]).collect();
                let maps = ActiveMaps::new(
                    mesh,
                    &geom,
                    basis.as_ref(),
                    &a.modes,
                    &weight,
                    &a.clusters,
                    modal.dim(),
                    &|row_z: &[f64], row_w: &mut [f64]| modal.project(row_z, row_w),
                )?;
                Some(ActiveState {
                    constant: maps.constant_gradient(),
                    load: vec![0.0; modal.dim()],
                    activation: vec![0.0; maps.num_modes()],
                    maps,
                    signal: a.signal.clone(),
                })
            }
            None => None,
        };
        let cluster_weight = avg.totals.clone();
        let scratch = map
            .ranges
            .iter()
            .map(|&(lo, hi)| {
                let nb = hi - lo;
                BlockScratch {
                    grads: vec![0.0; 9 * nb],
                    y: vec![0.0; 9 * nb],
                    partial: vec![0.0; modal.dim()],
                }
            })
            .collect();
        let factorization_s = t2.elapsed().as_secs_f64();

        Ok(ReducedSim {
            linear,
            config,
            basis,
            rest: mesh.vertices.iter().flatten().copied().collect(),
            clusters: r,
            map,
            scratch,
            cluster_weight,
            mass_op,
            mass_r,
            laplacian_r,
            f_w,
            z: vec![0.0; k],
            zdot: vec![0.0; k],
            w: vec![0.0; modal.dim()],
            w_dot: vec![0.0; modal.dim()],
            modal,
            rotations: vec![Matrix3::identity(); r],
            rig,
            active,
            contact: None,
            parallel: true,
            time: 0.0,
            initial: None,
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

    /// Reduced coordinates z (u = B z, the secondary motion with a rig).
    pub fn coordinates(&self) -> &[f64] {
        &self.z
    }

    /// Sets the reduced velocity to the M-orthogonal projection of a full velocity field (flat
    /// 3n): ż = M_r⁺ Bᵀ M v, the subspace velocity closest in the kinetic-energy norm (in modal
    /// coordinates ẇ = Tᵀ Bᵀ M v, since T Tᵀ = M_r⁺).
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
        self.modal.project(&rhs, &mut self.w_dot);
        self.modal.to_coordinates(&self.w_dot, &mut self.zdot);
        Ok(())
    }

    /// One implicit Euler step by local-global iterations, the rig following its animation.
    pub fn step(&mut self) -> Result<ReducedStepStats> {
        self.step_with(StepInput::default())
    }

    /// One step with a live rig pose and/or extra forces (see [`StepInput`]). The forces are
    /// projected on the subspace (Bᵀf, an O(n·k) product: the one part of such a step that
    /// touches the mesh).
    pub fn step_with(&mut self, input: StepInput) -> Result<ReducedStepStats> {
        input.validate(self.rig.as_ref().map(|r| r.p.len()), self.rest.len())?;
        if self.initial.is_none() {
            self.initial = Some(self.state());
        }
        let extra = input.forces.map(|f| {
            let mut fw = vec![0.0; self.modal.dim()];
            self.modal.project(&self.basis.apply_transpose(f), &mut fw);
            fw
        });
        if self.parallel {
            super::on_pool_worker(|| self.step_on_worker(input.rig, extra.as_deref()))
        } else {
            self.step_on_worker(input.rig, extra.as_deref())
        }
    }

    /// The step itself: `live_pose` replaces the animation's p_{n+1}, `extra_w` (Tᵀ Bᵀ f of the
    /// step's forces) adds to the constant load.
    fn step_on_worker(
        &mut self,
        live_pose: Option<&[f64]>,
        extra_w: Option<&[f64]>,
    ) -> Result<ReducedStepStats> {
        let kw = self.modal.dim();
        let h = self.config.dt;
        // Right-hand side of the global step without the rotation terms, in modal coordinates
        // (where M_r is the identity).
        let c1 = 1.0 / (h * h);
        let c2 = self.config.rayleigh_alpha / h;
        let mut rhs: Vec<f64> = (0..kw)
            .map(|i| c1 * (self.w[i] + h * self.w_dot[i]) + c2 * self.w[i] + self.f_w[i])
            .collect();
        if let Some(extra) = extra_w {
            rhs.iter_mut().zip(extra).for_each(|(b, f)| *b += f);
        }
        let mut p_next = None;
        if let Some(rig) = &mut self.rig {
            let pn = match live_pose {
                Some(p) => p.to_vec(),
                None => rig.animation.coordinates_at(self.time + h)?,
            };
            // Rig inertia and ARAP coupling, and the rig's share of every cluster gradient.
            let drive: Vec<f64> = (0..rig.p.len())
                .map(|i| {
                    let dp = pn[i] - rig.p[i];
                    c1 * (dp - h * rig.p_dot[i]) + c2 * dp
                })
                .collect();
            let mut tmp = vec![0.0; kw];
            gemv_mat(&rig.mass_coupling_w, &drive, &mut tmp);
            rhs.iter_mut().zip(&tmp).for_each(|(b, t)| *b -= t);
            gemv_mat(&rig.stiffness_coupling_w, &pn, &mut tmp);
            rhs.iter_mut().zip(&tmp).for_each(|(b, t)| *b -= t);
            rig_gradients(&rig.map, &pn, &mut rig.offsets);
            p_next = Some(pn);
        }
        if let Some(act) = &mut self.active {
            // The target of the step's end, Y(a(t_{n+1})); the warm-start rotations' load.
            act.signal.eval_into(self.time + h, &mut act.activation);
            act.maps.set_activation(&act.activation)?;
            act.maps.rotation_load(&mut act.load);
            rhs.iter_mut().zip(&act.constant).for_each(|(b, c)| *b -= c);
        }
        let mut w_b = rhs;
        self.modal.solve_in_place(&mut w_b);

        // Partials of the rotations carried over from the previous step (warm start).
        let group = self.group();
        for (b, sc) in self.scratch.iter_mut().enumerate() {
            let (lo, hi) = self.map.ranges[b];
            let clusters = lo / group..hi / group;
            match &self.linear {
                None => weighted_residuals(
                    &self.rotations[clusters],
                    &self.cluster_weight[lo..],
                    &mut sc.y,
                ),
                Some(l) => {
                    for (c, yc) in clusters.zip(sc.y.chunks_exact_mut(9 * group)) {
                        let fit = ClusterFit {
                            rotation: self.rotations[c],
                            gradient: l.gradients[c],
                        };
                        yc.copy_from_slice(&rotation_field::weighted_residuals(
                            &fit,
                            self.cluster_weight[c],
                        ));
                    }
                }
            }
            self.map.transpose_block(b, &sc.y, &mut sc.partial);
        }

        // x₀: the global step with the previous step's rotations (warm start; the inertial
        // prediction w_n + h ẇ_n saves 1–3 iterations on smooth motion, but on fast spins, where
        // neither start converges within the cap, it led to steps that gained energy). Then
        // iterate g = G(x) = global(local(x)) with Anderson extrapolation, safeguarded: an
        // extrapolated iterate whose fixed-point residual grew is replaced by the last plain
        // iterate. In modal coordinates the Euclidean norm is the mass norm. With contact,
        // every global step ends with the ground projection (friction measured from w_n).
        if let Some(c) = &mut self.contact {
            c.begin_step(&self.w);
        }
        let mut x = vec![0.0; kw];
        let contacts = self.global_step(&w_b, &mut x)?;
        let mut stats = ReducedStepStats {
            iterations: 1,
            contacts,
            ..Default::default()
        };
        let mut w = x.clone();
        let mut aa = Anderson::new(self.config.anderson_depth, kw);
        let mut g = vec![0.0; kw];
        let mut last_plain: Option<(Vec<f64>, f64)> = None;
        let mut extrapolated = false;
        // The Newton finish reads the clusters' passive energy alone: not with actuation or
        // contact, whose terms it does not model.
        let newton_allowed =
            self.config.newton_finish && self.active.is_none() && self.contact.is_none();
        let mut history = Vec::new();
        let mut switch_to_newton = false;
        for it in 2..=self.config.max_newton_iters {
            self.local_step(&x)?;
            stats.contacts = self.global_step(&w_b, &mut g)?;
            if g.iter().any(|v| !v.is_finite()) {
                return Err(Error::Solver(format!(
                    "reduced step at t = {:.6} produced a non-finite state",
                    self.time
                )));
            }
            let f: Vec<f64> = g.iter().zip(&x).map(|(a, b)| a - b).collect();
            let res = norm(&f);
            stats.iterations = it;
            w.copy_from_slice(&g);
            let size = step_change(&w, &self.w);
            if self.step_converged(res, size, &w, &mut stats) {
                stats.converged = true;
                break;
            }
            history.push(res);
            if newton_allowed
                && it >= NEWTON_CHECK_FROM
                && super::newton_finish::predicts_cap(
                    &history,
                    self.config.newton_tol * size,
                    self.config.max_newton_iters - it,
                )
            {
                switch_to_newton = true;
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
            // One global step with the previous rotations: nothing measured its residual.
            stats.converged = false;
        }
        if switch_to_newton && stats.iterations < self.config.max_newton_iters {
            self.newton_finish(&mut w, &w_b, &mut stats)?;
        }
        for i in 0..kw {
            self.w_dot[i] = (w[i] - self.w[i]) / h;
        }
        self.w = w;
        self.modal.to_coordinates(&self.w, &mut self.z);
        self.modal.to_coordinates(&self.w_dot, &mut self.zdot);
        if let (Some(rig), Some(pn)) = (&mut self.rig, p_next) {
            for i in 0..rig.p.len() {
                rig.p_dot[i] = (pn[i] - rig.p[i]) / h;
            }
            rig.p = pn;
        }
        self.time += h;
        Ok(stats)
    }

    /// The rest of the step's iterations as Newton on Φ from w, the last local-global iterate
    /// ([`super::newton_finish`]), with local-global's stopping test; the clusters' rotations
    /// end as those of the final w.
    fn newton_finish(
        &mut self,
        w: &mut [f64],
        w_b: &[f64],
        stats: &mut ReducedStepStats,
    ) -> Result<()> {
        let per = self.modal.inv_d.len();
        let d: Vec<f64> = (0..w.len())
            .map(|i| 1.0 / self.modal.inv_d[i % per])
            .collect();
        let objective = super::newton_finish::ClusterObjective {
            map: &self.map,
            weights: &self.cluster_weight,
            offsets: self.rig.as_ref().map(|r| r.offsets.as_slice()),
            d: &d,
            w_b,
            linear: self
                .linear
                .as_ref()
                .map(|l| (l.inverse_moment.as_slice(), l.moment.as_slice())),
        };
        let no_gradients: Vec<Matrix3<f64>> = Vec::new();
        let guess_gradients = self.linear.as_ref().map_or(&no_gradients, |l| &l.gradients);
        // The Hessian is factored at the switch and kept while it gives fast progress (a chord
        // iteration: each further iteration costs a gradient and two triangular solves);
        // refactored where the residual falls by less than CHORD_RATE or the line search finds
        // no decrease with the old one.
        let mut lin = objective.linearize(w, &self.rotations, guess_gradients, true)?;
        let mut system = objective.system(&lin)?;
        let mut fresh = true;
        while stats.iterations < self.config.max_newton_iters {
            let (it, next) = objective.iterate(w, &lin, &system)?;
            stats.iterations += 1;
            stats.newton_iterations += 1;
            let Some(next) = next else {
                if fresh {
                    // No decrease left to find: the step ends unconverged where it is.
                    break;
                }
                lin = objective.linearize(w, &lin.rotations, &lin.gradients, true)?;
                system = objective.system(&lin)?;
                fresh = true;
                continue;
            };
            let previous = objective.residual(&lin.gradient);
            lin = next;
            fresh = false;
            if self.step_converged(it.residual, step_change(w, &self.w), w, stats) {
                stats.converged = true;
                break;
            }
            // Only a step that goes on needs the new factor.
            if it.residual > CHORD_RATE * previous {
                lin = objective.linearize(w, &lin.rotations, &lin.gradients, true)?;
                system = objective.system(&lin)?;
                fresh = true;
            }
        }
        self.rotations.copy_from_slice(&lin.rotations);
        if let Some(l) = &mut self.linear {
            l.gradients.copy_from_slice(&lin.gradients);
        }
        Ok(())
    }

    /// The step's stopping test, for local-global and the Newton finish alike: the residual
    /// against the step's own change ‖w − w_n‖ (not ‖w‖, so large sags do not stop early nor
    /// motion near rest never), or below roundoff of ‖w‖; `size` is ‖w − w_n‖. Records the
    /// ratio in `stats`.
    fn step_converged(
        &self,
        residual: f64,
        size: f64,
        w: &[f64],
        stats: &mut ReducedStepStats,
    ) -> bool {
        stats.relative_change = if size > 0.0 { residual / size } else { 0.0 };
        residual <= self.config.newton_tol * size || residual <= ROUNDOFF_FLOOR * norm(w)
    }

    /// The state the next step starts from (see [`ReducedState`]).
    pub fn state(&self) -> ReducedState {
        ReducedState {
            time: self.time,
            modal: self.w.clone(),
            modal_velocity: self.w_dot.clone(),
            rotations: self
                .rotations
                .iter()
                .map(|r| std::array::from_fn(|i| r.as_slice()[i]))
                .collect(),
            rig: self.rig.as_ref().map(|r| (r.p.clone(), r.p_dot.clone())),
            active_rotations: self
                .active
                .as_ref()
                .map(|a| {
                    a.maps
                        .rotations()
                        .iter()
                        .map(|r| std::array::from_fn(|i| r.as_slice()[i]))
                        .collect()
                })
                .unwrap_or_default(),
            rotation_gradients: self
                .linear
                .as_ref()
                .map(|l| {
                    l.gradients
                        .iter()
                        .map(|r| std::array::from_fn(|i| r.as_slice()[i]))
                        .collect()
                })
                .unwrap_or_default(),
        }
    }

    /// Restores a state of this simulation (or of one with the same subspace, clusters and rig).
    pub fn set_state(&mut self, state: &ReducedState) -> Result<()> {
        let kw = self.modal.dim();
        check_vector("state.modal", &state.modal, kw)?;
        check_vector("state.modal_velocity", &state.modal_velocity, kw)?;
        if !state.time.is_finite() {
            return Err(Error::param("state.time", "must be finite"));
        }
        if state.rotations.len() != self.clusters {
            return Err(Error::param(
                "state.rotations",
                format!(
                    "expected {} clusters' rotations, got {}",
                    self.clusters,
                    state.rotations.len()
                ),
            ));
        }
        let flat: Vec<f64> = state.rotations.iter().flatten().copied().collect();
        check_vector("state.rotations", &flat, 9 * self.clusters)?;
        match (&self.rig, &state.rig) {
            (Some(r), Some((p, pd))) => {
                check_vector("state.rig", p, r.p.len())?;
                check_vector("state.rig", pd, r.p.len())?;
            }
            (None, None) => {}
            _ => {
                return Err(Error::param(
                    "state.rig",
                    "rig coordinates are given exactly when the simulation has a rig",
                ));
            }
        }
        let active_clusters = self.active.as_ref().map_or(0, |a| a.maps.num_clusters());
        if state.active_rotations.len() != active_clusters {
            return Err(Error::param(
                "state.active_rotations",
                format!(
                    "expected {active_clusters} active clusters' rotations, got {}",
                    state.active_rotations.len()
                ),
            ));
        }
        let flat: Vec<f64> = state.active_rotations.iter().flatten().copied().collect();
        check_vector("state.active_rotations", &flat, 9 * active_clusters)?;
        let gradients = state.rotation_gradients.len();
        let expected = self.linear.as_ref().map_or(0, |_| self.clusters);
        if gradients != 0 && gradients != expected {
            return Err(Error::param(
                "state.rotation_gradients",
                format!(
                    "expected {expected} (one per cluster with linear cluster rotations, or \
                     none), got {gradients}"
                ),
            ));
        }
        let flat: Vec<f64> = state.rotation_gradients.iter().flatten().copied().collect();
        check_vector("state.rotation_gradients", &flat, 9 * gradients)?;
        if let Some(l) = &mut self.linear {
            for (c, g) in l.gradients.iter_mut().enumerate() {
                *g = state
                    .rotation_gradients
                    .get(c)
                    .map_or(Matrix3::zeros(), |s| Matrix3::from_column_slice(s));
            }
        }
        if let Some(act) = &mut self.active {
            let rots: Vec<Matrix3<f64>> = state
                .active_rotations
                .iter()
                .map(|s| Matrix3::from_column_slice(s))
                .collect();
            act.maps.set_rotations(&rots);
        }
        self.time = state.time;
        self.w.clone_from(&state.modal);
        self.w_dot.clone_from(&state.modal_velocity);
        self.modal.to_coordinates(&self.w, &mut self.z);
        self.modal.to_coordinates(&self.w_dot, &mut self.zdot);
        for (r, s) in self.rotations.iter_mut().zip(&state.rotations) {
            *r = Matrix3::from_column_slice(s);
        }
        if let (Some(r), Some((p, pd))) = (&mut self.rig, &state.rig) {
            r.p.clone_from(p);
            r.p_dot.clone_from(pd);
        }
        Ok(())
    }

    /// Sets the secondary motion to subspace coordinates z and ż (u = B z; with a rig, on top of
    /// the current rig pose), keeping time and rig. Directions the modal coordinates dropped
    /// (see [`ReducedPrecompute::dropped_directions`]) are projected out: w = Tᵀ M_r z.
    pub fn set_coordinates(&mut self, z: &[f64], zdot: &[f64]) -> Result<()> {
        let k = self.z.len();
        check_vector("z", z, k)?;
        check_vector("zdot", zdot, k)?;
        let (mz, mzd) = (mul_vec(&self.mass_r, z), mul_vec(&self.mass_r, zdot));
        self.modal.project(&mz, &mut self.w);
        self.modal.project(&mzd, &mut self.w_dot);
        self.modal.to_coordinates(&self.w, &mut self.z);
        self.modal.to_coordinates(&self.w_dot, &mut self.zdot);
        Ok(())
    }

    /// Reduced velocities ż.
    pub fn coordinate_velocities(&self) -> &[f64] {
        &self.zdot
    }

    /// Back to the state before the first step (initial velocity included).
    pub fn reset(&mut self) -> Result<()> {
        match self.initial.clone() {
            Some(s) => self.set_state(&s),
            None => Ok(()),
        }
    }

    /// w = w_b + D⁻¹ Σ_b partial_b (the partials of the current rotations), then projected
    /// out of the ground; returns the number of contact points it had to move.
    fn global_step(&mut self, w_b: &[f64], w: &mut [f64]) -> Result<usize> {
        w.fill(0.0);
        for sc in &self.scratch {
            w.iter_mut().zip(&sc.partial).for_each(|(a, b)| *a += b);
        }
        if let Some(act) = &self.active {
            w.iter_mut().zip(&act.load).for_each(|(a, b)| *a += b);
        }
        self.modal.solve_in_place(w);
        w.iter_mut().zip(w_b).for_each(|(a, b)| *a += b);
        match &mut self.contact {
            Some(c) => c.project(w),
            None => Ok(0),
        }
    }

    /// Per block of clusters (in parallel when there are several): R_c = polar(I + S_c T w),
    /// then the block's partial of the global right-hand side; then the active clusters'.
    fn local_step(&mut self, w: &[f64]) -> Result<()> {
        self.passive_local_step(w)?;
        if let Some(act) = &mut self.active {
            act.maps.fit_rotations(w)?;
            act.maps.rotation_load(&mut act.load);
        }
        Ok(())
    }

    fn passive_local_step(&mut self, w: &[f64]) -> Result<()> {
        let group = self.group();
        let (map, weights) = (&self.map, &self.cluster_weight);
        let offsets = self.rig.as_ref().map(|r| r.offsets.as_slice());
        let mut empty: Vec<Matrix3<f64>> = Vec::new();
        let (linear, mut rest_gradients) = match &mut self.linear {
            Some(LinearRotations {
                inverse_moment,
                gradients,
                ..
            }) => (Some(inverse_moment.as_slice()), gradients.as_mut_slice()),
            None => (None, empty.as_mut_slice()),
        };
        type Chunk<'a> = (&'a mut [Matrix3<f64>], &'a mut [Matrix3<f64>]);
        let work = |(b, (sc, (rots, grads))): (usize, (&mut BlockScratch, Chunk<'_>))| {
            let lo = map.ranges[b].0;
            // The group of rows from row c of the block: F̄ − I = S_c T w (+ S_J p) and, with
            // linear rotations, the moments; R = polar(F̄) and y = 2W vec(R − I), or the linear
            // fit and its residuals.
            let mut rotate = |c: usize, g: &mut [f64]| -> Result<()> {
                if let Some(off) = offsets {
                    g.iter_mut()
                        .zip(&off[9 * (lo + c)..9 * (lo + c + group)])
                        .for_each(|(g, o)| *g += o);
                }
                let (cluster, at) = ((lo + c) / group, c / group);
                let not_finite = || {
                    Error::Solver(format!(
                        "cluster {cluster}: deformation gradient is not finite"
                    ))
                };
                match linear {
                    None => {
                        let f = Matrix3::from_column_slice(g) + Matrix3::identity();
                        let rot = &mut rots[at];
                        *rot = polar_rotation_near(&f, rot).ok_or_else(not_finite)?;
                        g.copy_from_slice(&weighted_residual(rot, weights[cluster]));
                    }
                    Some(inverse_moment) => {
                        let mut fit = ClusterFit {
                            rotation: rots[at],
                            gradient: grads[at],
                        };
                        let moments: &rotation_field::Moments = (&*g).try_into().expect("4 rows");
                        rotation_field::fit_cluster(moments, &inverse_moment[cluster], &mut fit)
                            .ok_or_else(not_finite)?;
                        (rots[at], grads[at]) = (fit.rotation, fit.gradient);
                        g.copy_from_slice(&rotation_field::weighted_residuals(
                            &fit,
                            weights[cluster],
                        ));
                    }
                }
                Ok(())
            };
            map.local_block(b, w, &mut sc.grads, &mut sc.partial, group, &mut rotate)
        };
        let mut chunks: Vec<Chunk<'_>> = Vec::with_capacity(map.ranges.len());
        let mut rest = self.rotations.as_mut_slice();
        for &(lo, hi) in &map.ranges {
            let count = (hi - lo) / group;
            let (head, tail) = rest.split_at_mut(count);
            let split = count.min(rest_gradients.len());
            let (g_head, g_tail) = rest_gradients.split_at_mut(split);
            chunks.push((head, g_head));
            rest = tail;
            rest_gradients = g_tail;
        }
        // Parallel only with blocks to share and threads to share them (a one-thread pool would
        // only add a hand-off per iteration); the result is the same either way.
        if self.parallel && self.scratch.len() > 1 && rayon::current_num_threads() > 1 {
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
        let group = self.group();
        let mut grads = vec![0.0; 9 * self.clusters * group];
        self.map.apply(&self.w, &mut grads);
        let mut lz = vec![0.0; self.z.len()];
        gemv_mat(&self.laplacian_r, &self.z, &mut lz);
        let mut quad = 0.5 * dot(&self.z, &lz);
        if let Some(rig) = &self.rig {
            // ½ uᵀLu with u = Jp + Bz, and the rig's share of the cluster gradients.
            let mut rig_grads = vec![0.0; 9 * self.clusters * group];
            rig_gradients(&rig.map, &rig.p, &mut rig_grads);
            add_into(&mut grads, &rig_grads);
            quad += dot(&self.w, &mul_vec(&rig.stiffness_coupling_w, &rig.p))
                + 0.5 * dot(&rig.p, &mul_vec(&rig.rig_laplacian, &rig.p));
        }
        let mut rot_part = 0.0;
        for (c, g) in grads.chunks_exact(9 * group).enumerate() {
            let not_finite =
                || Error::Solver(format!("cluster {c}: deformation gradient is not finite"));
            let weight = self.cluster_weight[c];
            match &self.linear {
                None => {
                    let f = Matrix3::from_column_slice(g) + Matrix3::identity();
                    let svd = signed_svd(&f).ok_or_else(not_finite)?;
                    rot_part += 2.0 * weight * (f.trace() - svd.sigma.sum());
                }
                Some(l) => {
                    // The minimum over R and Θ, settled from the last iterate's.
                    let mut fit = ClusterFit {
                        rotation: self.rotations[c],
                        gradient: l.gradients[c],
                    };
                    let moments: &rotation_field::Moments = g.try_into().expect("4 rows");
                    rotation_field::settle_cluster(moments, &l.inverse_moment[c], &mut fit)
                        .ok_or_else(not_finite)?;
                    rot_part +=
                        rotation_field::rotation_energy(moments, &l.moment[c], &fit, weight);
                }
            }
        }
        if let Some(act) = &self.active {
            // The Laplacian's quadratic already holds the active ½wᵀL_γw.
            rot_part += act.maps.energy_without_quadratic(&self.w)?;
        }
        Ok(quad + rot_part)
    }

    /// Kinetic + elastic − work of the constant external force (conserved by exact dynamics
    /// without damping; implicit Euler may only dissipate it). In modal coordinates
    /// ½żᵀM_rż = ½‖ẇ‖² and the couplings are the step's own.
    pub fn total_energy(&self) -> Result<f64> {
        let mut kinetic = 0.5 * dot(&self.w_dot, &self.w_dot);
        if let Some(rig) = &self.rig {
            kinetic += dot(&self.w_dot, &mul_vec(&rig.mass_coupling_w, &rig.p_dot))
                + 0.5 * dot(&rig.p_dot, &mul_vec(&rig.rig_mass, &rig.p_dot));
        }
        Ok(kinetic + self.elastic_energy()? - dot(&self.f_w, &self.w))
    }

    /// Whether a step splits its cluster work over the thread pool (default on). Results are
    /// bit-identical either way; off suits many simulations run in parallel, one per thread.
    pub fn set_parallel(&mut self, parallel: bool) {
        self.parallel = parallel;
    }

    /// Ground contact: every global step projects the contact points out of the ground with
    /// friction (see [`crate::sim::contact`]). Not with a rig.
    pub fn set_contact(&mut self, contact: Contact) -> Result<()> {
        if self.rig.is_some() {
            return Err(Error::param(
                "contact",
                "contact with a rig is not supported",
            ));
        }
        contact.check_points(self.rest.len() / 3)?;
        let (k, kw) = (self.z.len(), self.modal.dim());
        let np = contact.vertices.len();
        let mut rows = Mat::<f64>::zeros(3 * np, kw);
        let mut b = vec![0.0; 3 * k];
        let mut row_w = vec![0.0; kw];
        let mut rest = Vec::with_capacity(3 * np);
        for (c, &v) in contact.vertices.iter().enumerate() {
            self.basis.vertex_rows(v, &mut b);
            for d in 0..3 {
                self.modal.project(&b[d * k..(d + 1) * k], &mut row_w);
                rows.row_mut(3 * c + d)
                    .iter_mut()
                    .zip(&row_w)
                    .for_each(|(a, x)| *a = *x);
                rest.push(self.rest[3 * v + d]);
            }
        }
        let inv_d: Vec<f64> = (0..kw)
            .map(|i| self.modal.inv_d[i % self.modal.inv_d.len()])
            .collect();
        self.contact = Some(ReducedContact::new(contact, rows, rest, inv_d));
        Ok(())
    }

    /// Replaces the actuation signal (same number of modes); the next step follows it.
    pub fn set_signal(&mut self, signal: Signal) -> Result<()> {
        let Some(act) = &mut self.active else {
            return Err(Error::param(
                "actuation.signal",
                "the simulation is not actuated",
            ));
        };
        signal.check_for(act.activation.len())?;
        act.signal = signal;
        Ok(())
    }

    /// The activation a of the last step (empty when not actuated).
    pub fn activation(&self) -> &[f64] {
        self.active.as_ref().map_or(&[], |a| &a.activation)
    }

    /// ‖v‖²_{M_r} style reduced mass (for error norms on reduced quantities).
    pub fn reduced_mass(&self) -> &Mat<f64> {
        &self.mass_r
    }
}

fn gemv_mat(a: &Mat<f64>, x: &[f64], y: &mut [f64]) {
    gemv_seq(a.as_ref(), x, y);
}

/// The rig's share S_J p of every cluster gradient (p in z's 4b × 3 row-major layout; the map
/// reads it by columns).
fn rig_gradients(map: &GradientMap, p: &[f64], out: &mut [f64]) {
    let mut columns = vec![0.0; p.len()];
    to_columns(p, &mut columns);
    map.apply(&columns, out);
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

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// The basis must vanish at pinned vertices (pins live in the subspace).
pub(crate) fn check_pins(basis: &dyn Subspace, pinned: &[bool]) -> Result<()> {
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

/// [`weighted_residual`] for a block's clusters.
fn weighted_residuals(rots: &[Matrix3<f64>], weights: &[f64], y: &mut [f64]) {
    for (c, (rot, yc)) in rots.iter().zip(y.chunks_exact_mut(9)).enumerate() {
        yc.copy_from_slice(&weighted_residual(rot, weights[c]));
    }
}
