//! Subspace mixed FEM (Trusty, Benchekroun, Grinspun, Kaufman, Levin, "Subspace Mixed Finite
//! Elements for Real-Time Heterogeneous Elastodynamics", SIGGRAPH Asia 2023), and the standard
//! reduced FEM it is compared with, in the same subspace u = B z and on the same cubature.
//!
//! Each cubature point c (one tet per cluster carrying the cluster's volume, or the cluster's
//! volume-averaged deformation gradient: [`CubatureKind`]) has F_c(z) = I + G_c z, G_c 9 × k and
//! constant. Implicit Euler is
//!
//!   min_z  E_I(z) + Σ_c V_c Ψ(F_c(z)),  E_I = ½h⁻²‖z − y‖²_{M_r} + ½αh⁻¹‖z − z_n‖²_{M_r} − f_rᵀz.
//!
//! **Standard** reduced FEM solves it by Newton with the PSD-projected ∂²Ψ/∂F². **Mixed** keeps a
//! symmetric stretch s_c (6 numbers) per point with the constraint S(F_c(z)) = s_c and minimizes
//! E_I(z) + Σ V_c Ψ(s_c) over (z, s). SQP with the constraint linearized, s_c + ds_c =
//! S_c + J_c dz (J_c = ∂S/∂F · G_c), and the multiplier λ_c = ∇Ψ(s_c) + H_c ds_c from
//! stationarity in s, eliminates ds and λ point by point, leaving one dense k × k system
//!
//!   [c₁M_r + Σ V_c J_cᵀ H_c J_c] dz = −∇E_I − Σ V_c J_cᵀ (∇Ψ(s_c) + H_c (S_c − s_c)),
//!
//! with c₁ = h⁻² + αh⁻¹ and H_c the PSD-projected Hessian of Ψ in s. The rotation of F never
//! enters the system (∂S/∂F annihilates it), which is why stiff parts turn freely in a few
//! iterations, where Newton on Ψ(F) sees their full stiffness along every rotation of the
//! linearization and locks. A step is accepted along dz, ds by backtracking on the ℓ1 merit
//! function E_I + Σ V_c Ψ(s_c) + ρ Σ V_c ‖S(F_c) − s_c‖₁ with ρ twice the largest multiplier.
//! At convergence s_c = S(F_c) and the step is the implicit Euler step of Σ V_c Ψ(F_c): an
//! isotropic Ψ depends on F only through S.
//!
//! The system matrix need not be exact for that fixed point: the right-hand side, the stretch
//! update and the merit function are. On a componentwise basis the default
//! ([`MixedHessian::Incremental`]) measures the stretch change in the frame of the current F,
//! D = sym(Rᵀ dF S⁻¹), which still charges nothing for rotations and costs less than half the
//! exact form's flops; points much stiffer than the softest keep the exact form.

use super::SimConfig;
use super::drive::{Drive, ReducedDrive};
use super::full::dot;
use super::gradient_map::{GradientMap, scalar_gradients};
use super::input::check_vector;
use super::stretch::{
    Mat6, Vec6, energy_on_stretch, from_six, psi_on_stretch, stretch_and_jacobian_near,
    stretch_near,
};
use crate::cubature::ClusterAverage;
use crate::error::{Error, Result};
use crate::fem::operators::vertex_mass_operator;
use crate::fem::{ElementGeometry, EnergyModel, Lame, mass};
use crate::linalg::dense::gemv_seq;
use crate::mesh::TetMesh;
use crate::subspace::Subspace;
use faer::linalg::solvers::Solve;
use faer::{Accum, Mat, Par};
use nalgebra::{Matrix3, SMatrix, SVector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// How the reduced step treats the elastic energy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Formulation {
    /// Stretch variables and SQP (subspace mixed FEM).
    Mixed,
    /// Newton on Ψ(F(z)) (standard reduced FEM, the paper's baseline).
    Standard,
}

/// Where the energy is sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CubatureKind {
    /// One tet per cluster (nearest the cluster's feature centroid), weighted by the cluster's
    /// volume, with its own material (the paper's).
    #[default]
    Representative,
    /// The cluster's volume-averaged deformation gradient and volume-averaged Lamé parameters.
    Averaged,
}

/// The cubature points: their gradient maps G (9P × k, column-major F per point), weights
/// (volumes) and materials.
pub struct Cubature {
    /// The step's form of G: dense, or for a componentwise basis only its scalar maps (a dense
    /// G would be 9 × more values that no step reads: 3 MB on pegasus).
    map: PointMap,
    pub volume: Vec<f64>,
    pub lame: Vec<Lame>,
}

/// How the step reads the points' gradient maps.
enum PointMap {
    /// G, and Gᵀ (k × 9P) column-major for the step's rank updates (a point's columns
    /// contiguous).
    Dense { g: Mat<f64>, gt: Vec<f64> },
    /// For a basis B̂ ⊗ I₃: X̂ (k/3 × 3P, column-major), column 3c + s holding ĝ_c[·][s], with
    /// F_c[i][s] = δ_is + Σ_j z[3j + i] ĝ_c[j][s] ([`scalar_gradients`]).
    /// `xt` = X̂ᵀ stored column-major too, so that G z is a product with a tall column-major
    /// matrix (its columns the points' values for one coordinate), which vectorizes, rather
    /// than k̂-long dot products per point.
    Scalar { x: Mat<f64>, xt: Mat<f64> },
}

impl Cubature {
    /// The points of `avg` (rows: a point's tets and weights summing to 1, `totals` its volume),
    /// each with the `avg`-weighted mean of its tets' Lamé parameters.
    pub fn new(
        mesh: &TetMesh,
        geom: &ElementGeometry,
        basis: &dyn Subspace,
        avg: &ClusterAverage,
        lame: &[Lame],
    ) -> Result<Self> {
        let (p, k) = (avg.num_clusters(), basis.dim());
        if lame.len() != mesh.num_tets() {
            return Err(Error::param("materials", "one material per tet"));
        }
        let map = match basis.as_componentwise() {
            Some(scalar) => {
                let x = scalar_gradients(mesh, geom, scalar, avg);
                let xt = x.transpose().to_owned();
                PointMap::Scalar { x, xt }
            }
            None => {
                // The same per-point maps the reduced integrator uses, in their dense form.
                let map = GradientMap::dense(mesh, geom, basis, avg);
                let mut g = Mat::<f64>::zeros(9 * p, k);
                for (block, &(lo, hi)) in map.dense_blocks().iter().zip(&map.ranges) {
                    g.subrows_mut(9 * lo, 9 * (hi - lo)).copy_from(block);
                }
                let gt = (0..9 * p)
                    .flat_map(|j| g.row(j).iter().copied().collect::<Vec<_>>())
                    .collect();
                PointMap::Dense { g, gt }
            }
        };
        let lame = (0..p)
            .map(|c| {
                let (mut mu, mut lambda) = (0.0, 0.0);
                for q in avg.ptr[c]..avg.ptr[c + 1] {
                    let l = lame[avg.tets[q] as usize];
                    mu += avg.weights[q] * l.mu;
                    lambda += avg.weights[q] * l.lambda;
                }
                Lame { mu, lambda }
            })
            .collect();
        Ok(Cubature {
            map,
            volume: avg.totals.clone(),
            lame,
        })
    }

    /// G z (9 per point).
    fn apply(&self, z: &[f64]) -> Vec<f64> {
        match &self.map {
            PointMap::Dense { g, .. } => mul(g.as_ref(), z),
            // Row 3c + s of X̂ᵀ Ẑ (Ẑ = z as k/3 × 3 row-major) is row s of F_cᵀ: the 9 values
            // of column-major F_c, in order.
            PointMap::Scalar { xt, .. } => three_column_product(xt.as_ref(), z),
        }
    }

    /// Gᵀ y (y: 9 per point).
    fn apply_transpose(&self, y: &[f64]) -> Vec<f64> {
        match &self.map {
            PointMap::Dense { g, .. } => mul(g.transpose(), y),
            PointMap::Scalar { x, .. } => three_column_product(x.as_ref(), y),
        }
    }

    /// G as a dense 9P × k matrix, for checks against the maps the step uses: for a
    /// componentwise basis, G[9c + 3s + i, 3j + i] = ĝ_c[j][s].
    #[cfg(test)]
    fn dense_map(&self) -> Mat<f64> {
        match &self.map {
            PointMap::Dense { g, .. } => g.clone(),
            PointMap::Scalar { x, .. } => {
                let mut g = Mat::<f64>::zeros(9 * self.num_points(), self.dim());
                for col in 0..x.ncols() {
                    let (c, s) = (col / 3, col % 3);
                    for j in 0..x.nrows() {
                        for i in 0..3 {
                            g[(9 * c + 3 * s + i, 3 * j + i)] = x[(j, col)];
                        }
                    }
                }
                g
            }
        }
    }

    /// k, the dimension of the basis the points' maps read (a componentwise basis has k/3
    /// scalar coordinates).
    pub fn dim(&self) -> usize {
        match &self.map {
            PointMap::Dense { g, .. } => g.ncols(),
            PointMap::Scalar { x, .. } => 3 * x.nrows(),
        }
    }

    pub fn num_points(&self) -> usize {
        self.volume.len()
    }
}

/// One mixed or standard step: iterations, convergence, the largest constraint residual
/// max_c ‖S(F_c) − s_c‖_F at its end (0 for the standard formulation), line-search halvings.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MixedStepStats {
    pub iterations: usize,
    pub converged: bool,
    pub constraint_residual: f64,
    pub halvings: usize,
}

pub struct MixedSim {
    pub config: SimConfig,
    pub formulation: Formulation,
    energy: EnergyModel,
    basis: Arc<dyn Subspace>,
    rest: Vec<f64>,
    cubature: Cubature,
    mass_op: faer::sparse::SparseColMat<usize, f64>,
    mass_r: Mat<f64>,
    f_r: Vec<f64>,
    pub z: Vec<f64>,
    pub zdot: Vec<f64>,
    /// The stretch of each point (mixed formulation).
    pub stretch: Vec<Vec6>,
    /// Each point's polar rotation at the last linearization: the warm start of the next.
    rotation: Vec<Matrix3<f64>>,
    /// The step's k × rP matrix A, kept between iterations: a fresh 2 MB allocation each time
    /// costs page faults.
    a_buffer: Vec<f64>,
    /// Driven vertex sets, as quadratics in z.
    drives: Vec<ReducedDrive>,
    pub time: f64,
    /// Each point's factor of ∂²Ψ/∂s² for the energies quadratic in s (ARAP, corotational),
    /// whose Hessian depends on the material alone: factored once, not every iteration.
    constant_stretch_factors: Option<Vec<Mat6>>,
    /// Which points the componentwise assembly forms in the exact and which in the
    /// incremental form ([`MixedHessian`]); all exact unless [`MixedSim::set_hessian`] chose
    /// the incremental system.
    split: SystemSplit,
}

/// Which matrix the mixed step solves with. The right-hand side, the stretch update and the
/// merit function are exact either way, so every choice converges to the same (z, s); they
/// differ in the iterates on the way, which matters at the 1–3 iterations a real-time step
/// takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum MixedHessian {
    /// The incremental form where it applies (ARAP or corotational on a componentwise basis),
    /// the exact one elsewhere.
    #[default]
    Auto,
    /// Σ V_c G_cᵀ ∂S/∂Fᵀ H_c ∂S/∂F G_c with the exact derivative of the stretch (simkit's).
    Exact,
    /// The stretch change measured in the frame of the current F = R S: writing dF =
    /// R (Ω + D) S with Ω skew and D symmetric, the system charges D = sym(Rᵀ dF S⁻¹) as the
    /// change of stretch, 2μ‖D‖² + λ(tr D)². Rotations (Ω, dF = [ω]× F) cost nothing, as in
    /// the exact form, so stiff parts still turn freely; D differs from the exact dS by
    /// O(‖S − I‖) and equals it at unstretched points. With Ĝ_c = ĝ_c S⁻¹ it is μ‖Zᵀ Ĝ_c‖² +
    /// μ tr(BB) + λ tr(B)² (B = Rᵀ Zᵀ Ĝ_c): one rank-3 Laplacian shared by the three diagonal
    /// component blocks plus one outer product per component pair, 6 k̂² flops a point where
    /// the exact form takes 13.5 k̂² (corotational's λ adds 4.5 k̂²). Needs ARAP or
    /// corotational and a componentwise basis.
    Incremental,
}

/// Which points the componentwise assembly forms in the exact and which in the incremental
/// form ([`MixedHessian::Incremental`]). The incremental form's error in a point's block is
/// O(‖S_c − I‖) of that point's own stiffness. The iterates of a step stretch a stiff part far
/// beyond its physical strain (1e-5 where the converged strain is 1e-13 on a 1e12-contrast
/// bar), and that error times a stiffness 1e12 × the soft material's swamps the soft terms:
/// the direction no longer lowers the merit function, and on that bar from 0.9 s on every step
/// halved its line search 8 times and the swing froze. So points stiffer than [`EXACT_ABOVE`]
/// × the softest keep the exact form (pegasus: its one horn point).
struct SystemSplit {
    /// Points in the exact form, ascending.
    exact: Vec<usize>,
    /// Points in the incremental form, ascending.
    incremental: Vec<usize>,
    /// Whether any incremental point has λ > 0 (corotational), whose (tr D)² term adds a
    /// second outer product per pair.
    has_lambda: bool,
}

impl SystemSplit {
    /// Every point in the exact form.
    fn all_exact(points: usize) -> Self {
        SystemSplit {
            exact: (0..points).collect(),
            incremental: Vec::new(),
            has_lambda: false,
        }
    }
}

/// One thread's part of the componentwise system: its points' terms and its pair blocks.
type ThreadShare = (Vec<PointTerms>, Mat<f64>);

/// Stiffness (4μ + λ) ratio to the softest point above which a point keeps the exact system
/// under [`MixedHessian::Incremental`]: the cubature's stiffness bands' width.
const EXACT_ABOVE: f64 = crate::cubature::STIFFNESS_BAND;

/// What a point adds to the step's system besides its block Q (whose factor
/// [`MixedSim::point_terms`] returns beside it, for the assembly alone): the 9-vector q (G_cᵀ q
/// enters, weighted by the volume), the constraint value S_c and ∂s/∂F for the update.
struct PointTerms {
    /// The point's index: the componentwise assembly hands the terms back in its own order.
    point: usize,
    q_vec: SVector<f64, 9>,
    stretch: Vec6,
    jacobian: SMatrix<f64, 6, 9>,
    hessian6: Mat6,
    gradient6: Vec6,
    rotation: Matrix3<f64>,
    /// V_c Ψ, V_c ‖S_c − s_c‖₁ and ‖S_c − s_c‖_F: this point's part of [`MixedSim::evaluate`].
    parts: (f64, f64, f64),
}

fn bad_point(c: usize) -> Error {
    Error::Solver(format!(
        "cubature point {c}: the deformation gradient or the energy is not finite"
    ))
}

impl MixedSim {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        mesh: &TetMesh,
        energy: EnergyModel,
        density: &[f64],
        basis: Arc<dyn Subspace>,
        cubature: Cubature,
        loads: Option<&[f64]>,
        pinned: Option<&[bool]>,
        formulation: Formulation,
        config: SimConfig,
    ) -> Result<Self> {
        config.validate()?;
        if config.rayleigh_beta != 0.0 {
            return Err(Error::param(
                "solve.rayleigh_beta",
                "the mixed integrator supports mass-proportional damping only",
            ));
        }
        if energy == EnergyModel::Linear {
            return Err(Error::param(
                "material.model",
                "mixed FEM needs an energy of the stretch (arap, corotational or stable-neo-hookean)",
            ));
        }
        let (n, k) = (mesh.num_vertices(), basis.dim());
        if basis.num_vertices() != n || k == 0 {
            return Err(Error::param("subspace", "the basis does not fit the mesh"));
        }
        if cubature.dim() != k {
            return Err(Error::param(
                "cubature",
                "its gradient maps do not fit the basis",
            ));
        }
        if let Some(p) = pinned {
            super::reduced::check_pins(basis.as_ref(), p)?;
        }
        let geom = ElementGeometry::new(mesh)?;
        let mass_op = vertex_mass_operator(mesh, &geom, density, config.mass);
        let mass_r = basis.project_vertex_operator(mass_op.as_ref());
        let vertex_mass = mass::lumped_vertex_masses(mesh, &geom, density);
        let f_ext = mass::external_forces(&vertex_mass, config.gravity, loads)?;
        let f_r = basis.apply_transpose(&f_ext);
        let points = cubature.num_points();
        let constant_stretch_factors = match energy {
            EnergyModel::Arap | EnergyModel::Corotational => Some(
                (0..points)
                    .map(|c| {
                        energy_on_stretch(energy, cubature.lame[c], &to_identity())
                            .and_then(|(_, _, h6)| psd_factor(&h6))
                            .ok_or_else(|| bad_point(c))
                    })
                    .collect::<Result<Vec<Mat6>>>()?,
            ),
            _ => None,
        };
        Ok(MixedSim {
            config,
            formulation,
            energy,
            basis,
            rest: mesh.vertices.iter().flatten().copied().collect(),
            cubature,
            mass_op,
            mass_r,
            f_r,
            z: vec![0.0; k],
            zdot: vec![0.0; k],
            stretch: vec![to_identity(); points],
            rotation: vec![Matrix3::identity(); points],
            a_buffer: Vec::new(),
            drives: Vec::new(),
            time: 0.0,
            constant_stretch_factors,
            split: SystemSplit::all_exact(points),
        })
        .and_then(|mut sim: MixedSim| {
            sim.set_hessian(MixedHessian::Auto)?;
            Ok(sim)
        })
    }

    /// Chooses the mixed step's system matrix ([`MixedHessian`]). The standard formulation has
    /// no stretch and ignores it (a scene's setting then still serves its `mfem` runs). Asked
    /// for explicitly, the incremental form where it does not apply (an energy not
    /// quadratic in the stretch, a basis without componentwise structure) is an error naming
    /// `solve.mfem_hessian`; `Auto` then keeps the exact form.
    pub fn set_hessian(&mut self, hessian: MixedHessian) -> Result<()> {
        self.split = SystemSplit::all_exact(self.num_points());
        if hessian == MixedHessian::Exact || self.formulation != Formulation::Mixed {
            return Ok(());
        }
        let quadratic = matches!(self.energy, EnergyModel::Arap | EnergyModel::Corotational);
        if !matches!(
            (&self.cubature.map, quadratic),
            (PointMap::Scalar { .. }, true)
        ) {
            if hessian == MixedHessian::Auto {
                return Ok(());
            }
            let why = if quadratic {
                "\"incremental\" needs a componentwise basis (skinning or displacement modes)"
            } else {
                "\"incremental\" needs an energy quadratic in the stretch (arap or corotational)"
            };
            return Err(Error::param("solve.mfem_hessian", why));
        }
        let lame = &self.cubature.lame;
        let stiffness = |c: usize| 4.0 * lame[c].mu + lame[c].lambda;
        let softest = (0..lame.len()).map(stiffness).fold(f64::INFINITY, f64::min);
        // A negative λ (ν < 0, corotational) would need a negative outer product; such points
        // keep the exact form too.
        let negative_lambda =
            |c: usize| self.energy == EnergyModel::Corotational && lame[c].lambda < 0.0;
        let (exact, incremental): (Vec<usize>, Vec<usize>) = (0..lame.len())
            .partition(|&c| stiffness(c) > EXACT_ABOVE * softest || negative_lambda(c));
        let has_lambda = self.energy == EnergyModel::Corotational
            && incremental.iter().any(|&c| lame[c].lambda > 0.0);
        self.split = SystemSplit {
            exact,
            incremental,
            has_lambda,
        };
        Ok(())
    }

    /// The system matrix the mixed step uses (incremental where any point takes it).
    pub fn hessian(&self) -> MixedHessian {
        if !self.split.incremental.is_empty() {
            MixedHessian::Incremental
        } else {
            MixedHessian::Exact
        }
    }

    pub fn dim(&self) -> usize {
        self.z.len()
    }

    pub fn num_points(&self) -> usize {
        self.cubature.num_points()
    }

    pub fn reduced_mass(&self) -> &Mat<f64> {
        &self.mass_r
    }

    /// Every point's F = I + G z (column-major, 9 per point).
    fn gradients(&self, z: &[f64]) -> Vec<f64> {
        let mut out = self.cubature.apply(z);
        for f in out.chunks_exact_mut(9) {
            f[0] += 1.0;
            f[4] += 1.0;
            f[8] += 1.0;
        }
        out
    }

    /// E_I(z) − f_rᵀz (the inertial part of the step's objective).
    fn inertia(&self, z: &[f64], y: &[f64], z_n: &[f64]) -> f64 {
        let (h, alpha) = (self.config.dt, self.config.rayleigh_alpha);
        let a: Vec<f64> = z.iter().zip(y).map(|(z, y)| z - y).collect();
        let mut e = 0.5 / (h * h) * quad(&self.mass_r, &a) - dot(&self.f_r, z);
        // The damping term's k × k product only where there is damping (the line search
        // evaluates this once a try).
        if alpha != 0.0 {
            let b: Vec<f64> = z.iter().zip(z_n).map(|(z, zn)| z - zn).collect();
            e += 0.5 * alpha / h * quad(&self.mass_r, &b);
        }
        e
    }

    /// Point c's terms, and L with Q = L Lᵀ (its first 6 columns, mixed; 9, standard) when
    /// `with_factor` (the incremental system does without; zeros then).
    fn point_terms(
        &self,
        c: usize,
        f: &[f64],
        s: &Vec6,
        with_factor: bool,
    ) -> Result<(PointTerms, SMatrix<f64, 9, 9>)> {
        let fm = Matrix3::from_column_slice(f);
        let l = self.cubature.lame[c];
        match self.formulation {
            Formulation::Standard => {
                let (psi, p) = self
                    .energy
                    .density_and_stress(&fm, l)
                    .ok_or_else(|| bad_point(c))?;
                let h = self
                    .energy
                    .hessian(&fm, l, true)
                    .ok_or_else(|| bad_point(c))?;
                let terms = PointTerms {
                    point: c,
                    q_vec: SVector::<f64, 9>::from_column_slice(p.as_slice()),
                    stretch: Vec6::zeros(),
                    jacobian: SMatrix::zeros(),
                    hessian6: Mat6::zeros(),
                    gradient6: Vec6::zeros(),
                    rotation: Matrix3::identity(),
                    parts: (self.cubature.volume[c] * psi, 0.0, 0.0),
                };
                Ok((terms, psd_factor(&h).ok_or_else(|| bad_point(c))?))
            }
            Formulation::Mixed => {
                let mut rotation = self.rotation[c];
                let (s_f, jac) =
                    stretch_and_jacobian_near(&fm, &mut rotation).ok_or_else(|| bad_point(c))?;
                let (psi, g6, h6) =
                    energy_on_stretch(self.energy, l, s).ok_or_else(|| bad_point(c))?;
                let (v, gap) = (self.cubature.volume[c], s_f - s);
                let q_vec = jac.transpose() * (g6 + h6 * (s_f - s));
                let mut factor = SMatrix::<f64, 9, 9>::zeros();
                if with_factor {
                    let l6 = match &self.constant_stretch_factors {
                        Some(factors) => factors[c],
                        None => psd_factor(&h6).ok_or_else(|| bad_point(c))?,
                    };
                    factor
                        .fixed_view_mut::<9, 6>(0, 0)
                        .copy_from(&(jac.transpose() * l6));
                }
                let terms = PointTerms {
                    point: c,
                    q_vec,
                    stretch: s_f,
                    jacobian: jac,
                    hessian6: h6,
                    gradient6: g6,
                    rotation,
                    parts: merit_parts(v, psi, &gap),
                };
                Ok((terms, factor))
            }
        }
    }

    /// For a componentwise basis: every point's terms and c₁M_r + Σ V_c G_cᵀ Q_c G_c (lower
    /// triangle), fused per thread. Each half of the points goes through in chunks of
    /// [`CHUNK`]: a chunk's columns of Y, then their product into the thread's pair blocks,
    /// rather than all of Y (2 MB on pegasus, twice the cores' L2) written out in one pass and
    /// read back by the product in another.
    fn scalar_terms_and_system(
        &self,
        x: &Mat<f64>,
        grads: &[f64],
        s: &[Vec6],
        c1: f64,
        r: usize,
    ) -> Result<(Vec<PointTerms>, Mat<f64>)> {
        let kh = x.nrows();
        let SystemSplit {
            exact,
            incremental,
            has_lambda,
        } = &self.split;
        let has_lambda = *has_lambda;
        // A chunk's buffers: the exact points' columns of Y (18k̂ each) and, where the chunk's
        // points are not consecutive, their columns of X̂ gathered (3k̂ each); the incremental
        // points' Ĝ_c and W_c (and with λ a second W_c), 3 columns of k̂ each.
        let sets = if has_lambda { 2 } else { 1 };
        let width = 3 * (1 + sets) * kh;
        // Each thread's pair blocks get a seventh, the Laplacian Σ Ĝ_c Ĝ_cᵀ the diagonal ones
        // share ([`add_shared_laplacian`]).
        let run = |exact: &[usize], incremental: &[usize]| -> Result<ThreadShare> {
            let mut terms = Vec::with_capacity(exact.len() + incremental.len());
            let mut blocks = Mat::<f64>::zeros(kh, 7 * kh);
            let mut y = vec![0.0; 18 * kh * CHUNK.min(exact.len())];
            let mut xs = Vec::new();
            for chunk in exact.chunks(CHUNK) {
                let n = chunk.len();
                for (local, &c) in chunk.iter().enumerate() {
                    let (t, factor) = self.point_terms(c, &grads[9 * c..9 * c + 9], &s[c], true)?;
                    let l = &factor.as_slice()[..9 * r];
                    let block = &mut y[18 * kh * local..18 * kh * (local + 1)];
                    scalar_point_block(x, c, l, self.cubature.volume[c], block);
                    terms.push(t);
                }
                let consecutive = chunk[n - 1] - chunk[0] == n - 1;
                let x_chunk = if consecutive {
                    x.subcols(3 * chunk[0], 3 * n)
                } else {
                    xs.resize(3 * kh * n, 0.0);
                    for (local, &c) in chunk.iter().enumerate() {
                        let dst = &mut xs[3 * kh * local..3 * kh * (local + 1)];
                        for (s, d) in dst.chunks_exact_mut(kh).enumerate() {
                            d.copy_from_slice(
                                x.col(3 * c + s).try_as_col_major().unwrap().as_slice(),
                            );
                        }
                    }
                    faer::MatRef::from_column_major_slice(&xs[..3 * kh * n], kh, 3 * n)
                };
                accumulate_pair_blocks(
                    blocks.as_mut(),
                    x_chunk,
                    faer::MatRef::from_column_major_slice(&y[..18 * kh * n], 6 * kh, 3 * n),
                );
            }
            let mut w = vec![0.0; width * CHUNK.min(incremental.len())];
            for chunk in incremental.chunks(CHUNK) {
                let n = chunk.len();
                for (local, &c) in chunk.iter().enumerate() {
                    let (t, _) = self.point_terms(c, &grads[9 * c..9 * c + 9], &s[c], false)?;
                    let (lame, volume) = (self.cubature.lame[c], self.cubature.volume[c]);
                    let weights = [(lame.mu * volume).sqrt(), (lame.lambda * volume).sqrt()];
                    incremental_point_columns(
                        x,
                        c,
                        &t.rotation,
                        &t.stretch,
                        &weights[..sets],
                        &mut w[..width * n],
                        local,
                        n,
                    );
                    terms.push(t);
                }
                accumulate_incremental_blocks(
                    blocks.as_mut(),
                    faer::MatRef::from_column_major_slice(&w[..width * n], kh, width / kh * n),
                    n,
                    has_lambda,
                );
            }
            Ok((terms, blocks))
        };
        let (e0, e1) = exact.split_at(exact.len() / 2);
        let (i0, i1) = incremental.split_at(incremental.len() / 2);
        let (first, second) = rayon::join(|| run(e0, i0), || run(e1, i1));
        let ((mut terms, mut blocks), (rest, more)) = (first?, second?);
        terms.extend(rest);
        blocks += &more;
        add_shared_laplacian(&mut blocks);
        let mut hess = &self.mass_r * c1;
        add_pair_blocks(&mut hess, &blocks);
        Ok((terms, hess))
    }

    /// At coordinates z and stretches s, per point in parallel: Σ V_c Ψ (of F_c, standard; of
    /// s_c, mixed), Σ V_c ‖S(F_c) − s_c‖₁ and max_c ‖S(F_c) − s_c‖_F (both 0 for standard).
    fn evaluate(&self, z: &[f64], s: &[Vec6]) -> Result<(f64, f64, f64)> {
        self.evaluate_at(&self.gradients(z), s)
    }

    /// [`MixedSim::evaluate`] given every point's F (9 per point).
    fn evaluate_at(&self, grads: &[f64], s: &[Vec6]) -> Result<(f64, f64, f64)> {
        let parts: Vec<(f64, f64, f64)> = grads
            .par_chunks_exact(9)
            .enumerate()
            .map(|(c, f)| {
                let fm = Matrix3::from_column_slice(f);
                let (v, l) = (self.cubature.volume[c], self.cubature.lame[c]);
                Ok(match self.formulation {
                    Formulation::Standard => {
                        let psi = self.energy.density(&fm, l).ok_or_else(|| bad_point(c))?;
                        (v * psi, 0.0, 0.0)
                    }
                    Formulation::Mixed => {
                        let gap = stretch_near(&fm, &self.rotation[c])
                            .ok_or_else(|| bad_point(c))?
                            - s[c];
                        let psi =
                            psi_on_stretch(self.energy, l, &s[c]).ok_or_else(|| bad_point(c))?;
                        merit_parts(v, psi, &gap)
                    }
                })
            })
            .collect::<Result<_>>()?;
        Ok(parts.iter().fold((0.0, 0.0, 0.0f64), |a, p| {
            (a.0 + p.0, a.1 + p.1, a.2.max(p.2))
        }))
    }

    /// max_c ‖S(F_c(z)) − s_c‖ (Frobenius) of the current state.
    pub fn constraint_residual(&self) -> Result<f64> {
        Ok(self.evaluate(&self.z, &self.stretch)?.2)
    }

    /// One implicit Euler step: at most `config.max_newton_iters` SQP (mixed) or Newton
    /// (standard) iterations, stopped when the M_r-norm of the update falls below
    /// `config.newton_tol` times the step's own change (and, mixed, the constraint residual
    /// below `newton_tol`).
    ///
    /// The step runs on a pool worker ([`super::on_pool_worker`]; pegasus: the system assembly
    /// went from 0.38–0.50 to 0.27–0.30 ms an iteration).
    pub fn step(&mut self) -> Result<MixedStepStats> {
        super::on_pool_worker(|| self.step_in_pool())
    }

    fn step_in_pool(&mut self) -> Result<MixedStepStats> {
        let (h, k) = (self.config.dt, self.dim());
        let c1 = 1.0 / (h * h) + self.config.rayleigh_alpha / h;
        let drive = self.drive_quadratic(self.time + h);
        let drive_energy = |z: &[f64]| {
            drive
                .as_ref()
                .map_or(0.0, |(q, l)| 0.5 * quad(q, z) - dot(l, z))
        };
        let z_n = self.z.clone();
        let y: Vec<f64> = z_n.iter().zip(&self.zdot).map(|(z, v)| z + h * v).collect();
        // The iterations start from z_n, as simkit's examples do, not from the inertial
        // predictor y = z_n + h ż. Linear extrapolation turns a rotating part's rotation into a
        // stretch of ~(hω)²/2, which a part 1e12 times stiffer than its neighbours charges
        // with an energy far above the motion's: with 1–3 iterations the steps left much of it
        // behind and the swing gained energy until it diverged (E = 1e5 / 1e17 at h = 1/24 s,
        // after ~100 steps, both formulations). From z_n the stiff part starts unstretched and
        // every tested contrast (1e8–1e14) and cap (1–3) stays energy-bounded; pegasus's
        // trajectory error is unchanged (0.052 at 2 iterations, 40 steps).
        let mut z = z_n.clone();
        let mut s = self.stretch.clone();
        let mut stats = MixedStepStats {
            iterations: 0,
            converged: false,
            constraint_residual: 0.0,
            halvings: 0,
        };
        let p = self.num_points();
        // F at z, updated along the accepted steps (F(z + α dz) = F(z) + α G dz).
        let mut grads = self.gradients(&z);
        for _ in 0..self.config.max_newton_iters {
            stats.iterations += 1;
            // Q_c = L_c L_cᵀ (rank r: 6 for the mixed step's Dᵀ H₆ D, 9 for Newton). With a
            // dense G, Σ V_c G_cᵀ Q_c G_c = A Aᵀ with A's columns A_c = √V_c G_cᵀ L_c (k each):
            // one rank-rP update of the lower triangle, which is all the Cholesky factorization
            // reads; each point's terms and its columns of A in one parallel pass. With a
            // componentwise basis, from 3 × 3 blocks of Q_c instead, the point terms and the
            // block products fused chunk by chunk on each thread
            // ([`MixedSim::scalar_terms_and_system`]).
            let r = match self.formulation {
                Formulation::Mixed => 6,
                Formulation::Standard => 9,
            };
            let (terms, mut hess) = match &self.cubature.map {
                PointMap::Scalar { x, .. } => self.scalar_terms_and_system(x, &grads, &s, c1, r)?,
                PointMap::Dense { gt, .. } => {
                    let mut a_cols = std::mem::take(&mut self.a_buffer);
                    a_cols.resize(k * r * p, 0.0);
                    let terms: Vec<PointTerms> = a_cols
                        .par_chunks_mut(k * r)
                        .enumerate()
                        .map(|(c, block)| {
                            let (t, factor) =
                                self.point_terms(c, &grads[9 * c..9 * c + 9], &s[c], true)?;
                            let gt_c = faer::MatRef::from_column_major_slice(
                                &gt[9 * k * c..9 * k * (c + 1)],
                                k,
                                9,
                            );
                            faer::linalg::matmul::matmul(
                                faer::MatMut::from_column_major_slice_mut(block, k, r),
                                Accum::Replace,
                                gt_c,
                                faer::MatRef::from_column_major_slice(
                                    &factor.as_slice()[..9 * r],
                                    9,
                                    r,
                                ),
                                self.cubature.volume[c].sqrt(),
                                Par::Seq,
                            );
                            Ok(t)
                        })
                        .collect::<Result<_>>()?;
                    let hess = c1_mass_plus_aat(
                        &self.mass_r,
                        c1,
                        faer::MatRef::from_column_major_slice(&a_cols, k, r * p),
                    );
                    self.a_buffer = a_cols;
                    (terms, hess)
                }
            };
            if self.formulation == Formulation::Mixed {
                for t in &terms {
                    self.rotation[t.point] = t.rotation;
                }
            }
            let mut qv = vec![0.0; 9 * p];
            for t in &terms {
                let vol = self.cubature.volume[t.point];
                for (out, q) in qv[9 * t.point..9 * t.point + 9].iter_mut().zip(&t.q_vec) {
                    *out = vol * q;
                }
            }
            if let Some((q, _)) = &drive {
                hess += q;
            }
            let mut rhs: Vec<f64> = {
                let d: Vec<f64> = (0..k)
                    .map(|i| {
                        (z[i] - y[i]) / (h * h) + self.config.rayleigh_alpha / h * (z[i] - z_n[i])
                    })
                    .collect();
                let md = mul(self.mass_r.as_ref(), &d);
                (0..k).map(|i| self.f_r[i] - md[i]).collect()
            };
            let gq = self.cubature.apply_transpose(&qv);
            for (r, x) in rhs.iter_mut().zip(&gq) {
                *r -= x;
            }
            if let Some((q, l)) = &drive {
                let qz = mul(q.as_ref(), &z);
                for ((r, a), b) in rhs.iter_mut().zip(&qz).zip(l) {
                    *r -= a - b;
                }
            }
            let dz = crate::linalg::dense::solve_spd(hess, &rhs)?;
            // ds_c = S_c − s_c + J_c dz, and the multipliers λ_c = ∇Ψ(s_c) + H_c ds_c.
            let mut ds = vec![Vec6::zeros(); p];
            let mut rho = 0.0f64;
            let gdz = self.cubature.apply(&dz);
            if self.formulation == Formulation::Mixed {
                for t in &terms {
                    let c = t.point;
                    let gd = SVector::<f64, 9>::from_column_slice(&gdz[9 * c..9 * c + 9]);
                    ds[c] = t.stretch - s[c] + t.jacobian * gd;
                    let lambda = t.gradient6 + t.hessian6 * ds[c];
                    rho = rho.max(lambda.amax());
                }
                rho *= 2.0;
            }
            // Backtracking on the merit function (the step's energy, for standard).
            let merit = |z: &[f64], (elastic, gap, _): (f64, f64, f64)| {
                self.inertia(z, &y, &z_n) + drive_energy(z) + elastic + rho * gap
            };
            // φ₀'s parts at (z, s), summed from the points' terms.
            let start = terms.iter().fold((0.0, 0.0, 0.0f64), |a, t| {
                (a.0 + t.parts.0, a.1 + t.parts.1, a.2.max(t.parts.2))
            });
            let phi0 = merit(&z, start);
            let mut residual;
            let mut alpha = 1.0;
            let (mut z_try, mut s_try, mut grads_try);
            loop {
                z_try = z
                    .iter()
                    .zip(&dz)
                    .map(|(a, b)| a + alpha * b)
                    .collect::<Vec<f64>>();
                s_try = s
                    .iter()
                    .zip(&ds)
                    .map(|(a, b)| a + b * alpha)
                    .collect::<Vec<Vec6>>();
                grads_try = grads
                    .iter()
                    .zip(&gdz)
                    .map(|(a, b)| a + alpha * b)
                    .collect::<Vec<f64>>();
                let parts = self.evaluate_at(&grads_try, &s_try);
                residual = parts.as_ref().map_or(f64::INFINITY, |p| p.2);
                if matches!(parts, Ok(p) if merit(&z_try, p) <= phi0) || alpha < MIN_STEP {
                    break;
                }
                alpha *= 0.5;
                stats.halvings += 1;
            }
            z = z_try;
            s = s_try;
            grads = grads_try;
            let step: Vec<f64> = dz.iter().map(|d| alpha * d).collect();
            let change: Vec<f64> = z.iter().zip(&z_n).map(|(a, b)| a - b).collect();
            let (dn, cn) = (
                quad(&self.mass_r, &step).sqrt(),
                quad(&self.mass_r, &change).sqrt(),
            );
            let scale = quad(&self.mass_r, &z).sqrt();
            let small_step = dn <= self.config.newton_tol * cn.max(1e-12 * scale) || dn == 0.0;
            stats.constraint_residual = residual;
            if small_step && residual <= self.config.newton_tol.sqrt() * 1e-2 {
                stats.converged = true;
                break;
            }
        }
        if !z.iter().all(|v| v.is_finite()) {
            return Err(Error::Solver(
                "the mixed step diverged (non-finite coordinates)".into(),
            ));
        }
        for i in 0..k {
            self.zdot[i] = (z[i] - z_n[i]) / h;
        }
        self.z = z;
        self.stretch = s;
        self.time += h;
        Ok(stats)
    }

    /// Drives vertex sets by prescribed displacements ([`Drive`]), as penalty springs in the
    /// subspace.
    pub fn set_drives(&mut self, drives: Vec<Drive>) -> Result<()> {
        let n = self.rest.len() / 3;
        super::drive::check_vertices(
            &drives,
            |v| v < n,
            &format!("does not exist (the mesh has {n})"),
        )?;
        self.drives = drives
            .into_iter()
            .map(|d| ReducedDrive::new(d, self.basis.as_ref()))
            .collect();
        Ok(())
    }

    /// The active drives' springs at time t as ½ zᵀQz − lᵀz: (Q, l), None when none is active.
    fn drive_quadratic(&self, t: f64) -> Option<(Mat<f64>, Vec<f64>)> {
        let k = self.dim();
        let mut acc: Option<(Mat<f64>, Vec<f64>)> = None;
        for d in &self.drives {
            let Some(l) = d.linear_term(t, self.config.dt) else {
                continue;
            };
            let (q_sum, l_sum) = acc.get_or_insert_with(|| (Mat::zeros(k, k), vec![0.0; k]));
            *q_sum += &d.q;
            l_sum.iter_mut().zip(&l).for_each(|(a, b)| *a += b);
        }
        acc
    }

    /// Sets the velocity from a full-space one (3n): its M-orthogonal projection onto the basis.
    pub fn set_velocity(&mut self, v: &[f64]) -> Result<()> {
        check_vector("velocity", v, self.rest.len())?;
        // Bᵀ M v = M_r ż.
        let bt = self.basis.apply_transpose(&self.mass_times(v));
        let llt = self
            .mass_r
            .llt(faer::Side::Lower)
            .map_err(|_| Error::Solver("the reduced mass is singular".into()))?;
        let sol = llt.solve(faer::Col::<f64>::from_fn(bt.len(), |i| bt[i]));
        self.zdot = (0..bt.len()).map(|i| sol[i]).collect();
        Ok(())
    }

    /// M v for a flat 3n v (M the vertex mass operator, applied per component).
    fn mass_times(&self, v: &[f64]) -> Vec<f64> {
        let n = v.len() / 3;
        let vm = Mat::<f64>::from_fn(n, 3, |i, d| v[3 * i + d]);
        let mv = &self.mass_op * &vm;
        (0..3 * n).map(|i| mv[(i / 3, i % 3)]).collect()
    }

    pub fn positions(&self) -> Vec<f64> {
        let u = self.basis.apply(&self.z);
        self.rest.iter().zip(&u).map(|(x, u)| x + u).collect()
    }

    pub fn velocities(&self) -> Vec<f64> {
        self.basis.apply(&self.zdot)
    }

    pub fn displacement(&self) -> Vec<f64> {
        self.basis.apply(&self.z)
    }

    /// ½żᵀM_rż + Σ V_c Ψ(F_c(z)) − f_rᵀz on the cubature.
    pub fn total_energy(&self) -> Result<f64> {
        let grads = self.gradients(&self.z);
        let mut e = 0.5 * quad(&self.mass_r, &self.zdot) - dot(&self.f_r, &self.z);
        for (c, f) in grads.chunks_exact(9).enumerate() {
            e += self.cubature.volume[c]
                * self
                    .energy
                    .density(&Matrix3::from_column_slice(f), self.cubature.lame[c])
                    .ok_or_else(|| bad_point(c))?;
        }
        Ok(e)
    }
}

/// L with L Lᵀ = H for a PSD H (the projected Hessians): the Cholesky factor of H plus
/// 1e-12 of its trace on the diagonal, so null directions (rotations, for Newton's ∂²Ψ/∂F²)
/// factor too; None for non-finite H.
fn psd_factor<const N: usize>(h: &SMatrix<f64, N, N>) -> Option<SMatrix<f64, N, N>> {
    let shift = 1e-12 * h.trace().abs().max(f64::MIN_POSITIVE);
    let shifted = h + SMatrix::<f64, N, N>::identity() * shift;
    shifted.cholesky().map(|c| c.l())
}

/// dst += A Aᵀ on dst's lower triangle only, on the calling thread.
fn add_lower_aat(dst: faer::MatMut<'_, f64>, a: faer::MatRef<'_, f64>) {
    use faer::linalg::matmul::triangular::{BlockStructure, matmul};
    matmul(
        dst,
        BlockStructure::TriangularLower,
        Accum::Add,
        a,
        BlockStructure::Rectangular,
        a.transpose(),
        BlockStructure::Rectangular,
        1.0,
        Par::Seq,
    )
}

/// c₁M_r + A Aᵀ, lower triangle (all the Cholesky factorization reads). The product is split
/// by columns of A over two threads, each a sequential product: faer's own parallel split of
/// this small, wide product measured slower (0.55 against 0.46 ms on one thread, pegasus).
fn c1_mass_plus_aat(mass_r: &Mat<f64>, c1: f64, a: faer::MatRef<'_, f64>) -> Mat<f64> {
    let half = a.ncols() / 2;
    let (left, right) = (a.subcols(0, half), a.subcols(half, a.ncols() - half));
    let mut hess = mass_r * c1;
    let mut other = Mat::<f64>::zeros(a.nrows(), a.nrows());
    rayon::join(
        || add_lower_aat(hess.as_mut(), left),
        || add_lower_aat(other.as_mut(), right),
    );
    for j in 0..a.nrows() {
        for i in j..a.nrows() {
            hess[(i, j)] += other[(i, j)];
        }
    }
    hess
}

/// The pairs (i, i') of components whose blocks K^{ii'} the componentwise assembly forms:
/// the diagonal ones, then those below it.
const PAIRS: [(usize, usize); 6] = [(0, 0), (1, 1), (2, 2), (1, 0), (2, 0), (2, 1)];

/// Point c's columns of Y (6k̂ × 3P, k̂ = k/3) for [`accumulate_pair_blocks`]: for each pair
/// p = (i, i') of [`PAIRS`] and s, Y[p k̂ + b, 3c + s] = V_c Σ_s' Q[3s + i, 3s' + i'] ĝ_c[b][s'],
/// with Q = L Lᵀ (`l`: 9 × r column-major). `block` is the point's 3 columns, 18k̂ values.
fn scalar_point_block(x: &Mat<f64>, c: usize, l: &[f64], volume: f64, block: &mut [f64]) {
    let (kh, r) = (x.nrows(), l.len() / 9);
    let mut q = [[0.0f64; 9]; 9];
    for a in 0..9 {
        for b in 0..=a {
            let v = volume * (0..r).map(|t| l[9 * t + a] * l[9 * t + b]).sum::<f64>();
            q[a][b] = v;
            q[b][a] = v;
        }
    }
    let cols: [&[f64]; 3] =
        std::array::from_fn(|s| x.col(3 * c + s).try_as_col_major().unwrap().as_slice());
    for (s, column) in block.chunks_exact_mut(6 * kh).enumerate() {
        for (&(i, ip), out) in PAIRS.iter().zip(column.chunks_exact_mut(kh)) {
            let w = [q[3 * s + i][ip], q[3 * s + i][3 + ip], q[3 * s + i][6 + ip]];
            for (o, ((a, b), c)) in out.iter_mut().zip(cols[0].iter().zip(cols[1]).zip(cols[2])) {
                *o = w[0] * a + w[1] * b + w[2] * c;
            }
        }
    }
}

/// c₁M_r + Σ_c V_c G_cᵀ Q_c G_c (lower triangle) for a componentwise basis, where G_c's rows
/// for component i of F carry ĝ_c on the coordinates 3j + i alone: the entry at (3a + i,
/// 3b + i') is K^{ii'}[a][b] = Σ_c,s X̂[a, 3c + s] Y_p[b, 3c + s] (p = (i, i'), Y from
/// [`scalar_point_block`]), so K^{ii'} = X̂ Y_pᵀ. The three diagonal blocks (lower halves) and
/// the three below them fill the lower triangle: 9 k̂² · 3P/2 ≈ ½ of the dense form's
/// k² · 6P/2 flops for the mixed step's rank 6. The step forms it chunk by chunk
/// ([`MixedSim::scalar_terms_and_system`]); this is the same pieces in one call, for tests.
#[cfg(test)]
fn c1_mass_plus_blocks(
    mass_r: &Mat<f64>,
    c1: f64,
    x: faer::MatRef<'_, f64>,
    y: faer::MatRef<'_, f64>,
) -> Mat<f64> {
    let kh = x.nrows();
    let mut blocks = Mat::<f64>::zeros(kh, 6 * kh);
    accumulate_pair_blocks(blocks.as_mut(), x, y);
    let mut hess = mass_r * c1;
    add_pair_blocks(&mut hess, &blocks);
    hess
}

/// [K^00 K^11 K^22 | K^10 K^20 K^21] += X̂ Y_pᵀ over the points of `x` and `y` (k̂ × 6k̂; of
/// the diagonal blocks the lower halves only), on the calling thread.
fn accumulate_pair_blocks(
    mut out: faer::MatMut<'_, f64>,
    x: faer::MatRef<'_, f64>,
    y: faer::MatRef<'_, f64>,
) {
    use faer::linalg::matmul::triangular::{BlockStructure, matmul};
    let kh = x.nrows();
    for i in 0..3 {
        matmul(
            out.as_mut().subcols_mut(i * kh, kh),
            BlockStructure::TriangularLower,
            Accum::Add,
            x,
            BlockStructure::Rectangular,
            y.subrows(i * kh, kh).transpose(),
            BlockStructure::Rectangular,
            1.0,
            Par::Seq,
        );
    }
    faer::linalg::matmul::matmul(
        out.subcols_mut(3 * kh, 3 * kh),
        Accum::Add,
        x,
        y.subrows(3 * kh, 3 * kh).transpose(),
        1.0,
        Par::Seq,
    );
}

/// Point c's columns for [`accumulate_incremental_blocks`]: Ĝ_c = ĝ_c S⁻¹ and W_c = Ĝ_c Rᵀ
/// (k̂ × 3 each, ĝ_c the point's scalar map), Ĝ_c and W_c scaled by √(μV) and, with λ, a
/// second W_c by √(λV) (`weights`). `out` holds a chunk of `n` points: set t (Ĝ, W, W_λ) and
/// column a at column (3t + a) n + local. An S too near singular for S⁻¹ (a flattened tet)
/// is taken as I there, the form at an unstretched point.
#[allow(clippy::too_many_arguments)]
fn incremental_point_columns(
    x: &Mat<f64>,
    c: usize,
    rotation: &Matrix3<f64>,
    stretch: &Vec6,
    weights: &[f64],
    out: &mut [f64],
    local: usize,
    n: usize,
) {
    let kh = x.nrows();
    let s = from_six(stretch);
    let s_inv = s
        .try_inverse()
        .filter(|inv| inv.iter().all(|v| v.is_finite()) && inv.norm() * s.norm() < 1e8)
        .unwrap_or_else(Matrix3::identity);
    // Column a of Ĝ is ĝ · S⁻¹[:, a]; of W, ĝ · (S⁻¹Rᵀ)[:, a].
    let to_w = s_inv * rotation.transpose();
    let cols: [&[f64]; 3] =
        std::array::from_fn(|s| x.col(3 * c + s).try_as_col_major().unwrap().as_slice());
    let mut write = |set: usize, a: usize, w: [f64; 3]| {
        let col = (3 * set + a) * n + local;
        let dst = &mut out[col * kh..(col + 1) * kh];
        for (o, ((g0, g1), g2)) in dst.iter_mut().zip(cols[0].iter().zip(cols[1]).zip(cols[2])) {
            *o = w[0] * g0 + w[1] * g1 + w[2] * g2;
        }
    };
    for a in 0..3 {
        let scale = weights[0];
        write(0, a, std::array::from_fn(|k| scale * s_inv[(k, a)]));
        for (t, &weight) in weights.iter().enumerate() {
            write(1 + t, a, std::array::from_fn(|k| weight * to_w[(k, a)]));
        }
    }
}

/// [K^00 K^11 K^22 | K^10 K^20 K^21 | L] += the incremental system's products over a chunk
/// of `n` points (`w`: [`incremental_point_columns`], k̂ × 6n or 9n), L = Σ Ĝ Ĝᵀ (lower
/// half) the Laplacian the diagonal blocks share. With W_a the chunk's column a of
/// √(μV) Ĝ Rᵀ and Λ_a that of √(λV) Ĝ Rᵀ, μ tr(BB) + λ tr(B)² gives K^{ii'} = W_{i'} W_iᵀ
/// + Λ_i Λ_{i'}ᵀ: the transpose term crosses the components and the trace term does not.
fn accumulate_incremental_blocks(
    mut out: faer::MatMut<'_, f64>,
    w: faer::MatRef<'_, f64>,
    n: usize,
    has_lambda: bool,
) {
    let kh = w.nrows();
    let col = |set: usize, a: usize| w.subcols((3 * set + a) * n, n);
    add_lower_aat(out.as_mut().subcols_mut(6 * kh, kh), w.subcols(0, 3 * n));
    let sets = if has_lambda { 2 } else { 1 };
    for i in 0..3 {
        for t in 0..sets {
            add_lower_aat(out.as_mut().subcols_mut(i * kh, kh), col(1 + t, i));
        }
    }
    for (p, &(i, ip)) in PAIRS.iter().enumerate().skip(3) {
        let mut block = out.as_mut().subcols_mut(p * kh, kh);
        faer::linalg::matmul::matmul(
            block.as_mut(),
            Accum::Add,
            col(1, ip),
            col(1, i).transpose(),
            1.0,
            Par::Seq,
        );
        if has_lambda {
            faer::linalg::matmul::matmul(
                block.as_mut(),
                Accum::Add,
                col(2, i),
                col(2, ip).transpose(),
                1.0,
                Par::Seq,
            );
        }
    }
}

/// Adds the incremental system's shared Laplacian (the seventh block, lower half) to the three
/// diagonal pair blocks.
fn add_shared_laplacian(blocks: &mut Mat<f64>) {
    let kh = blocks.nrows();
    for i in 0..3 {
        for b in 0..kh {
            for a in b..kh {
                let v = blocks[(a, 6 * kh + b)];
                blocks[(a, i * kh + b)] += v;
            }
        }
    }
}

/// Adds the pair blocks' K^{ii'} ([`accumulate_pair_blocks`]) to the lower triangle of `hess`.
fn add_pair_blocks(hess: &mut Mat<f64>, blocks: &Mat<f64>) {
    let kh = blocks.nrows();
    for (p, &(i, ip)) in PAIRS.iter().enumerate() {
        for b in 0..kh {
            for a in 0..kh {
                let v = blocks[(a, p * kh + b)];
                // K^{ii'}[a][b] sits at (3a + i, 3b + i'); its mirror at (3b + i', 3a + i).
                let (row, col) = (3 * a + i, 3 * b + ip);
                if row >= col {
                    hess[(row, col)] += v;
                } else if i != ip {
                    hess[(col, row)] += v;
                }
            }
        }
    }
}

/// Points per chunk of [`MixedSim::scalar_terms_and_system`]: a chunk's Y columns (18 k̂ each,
/// 216 KB at k̂ = 47; the incremental form's 6 k̂) stay in a core's L2 cache between being
/// written and multiplied.
const CHUNK: usize = 32;

/// A · V with V = `v` read as a row-major (A's columns) × 3 matrix, the product row-major:
/// the componentwise maps' products (one thread). The product is formed column-major and
/// interleaved after: faer meets a row-major destination by transposing the problem, which
/// leaves a 3-row product that fills a quarter of its kernel (measured 18 against 9 µs for
/// G z on pegasus).
fn three_column_product(a: faer::MatRef<'_, f64>, v: &[f64]) -> Vec<f64> {
    let m = a.nrows();
    let mut cols = Mat::<f64>::zeros(m, 3);
    faer::linalg::matmul::matmul(
        cols.as_mut(),
        Accum::Replace,
        a,
        faer::MatRef::from_row_major_slice(v, a.ncols(), 3),
        1.0,
        Par::Seq,
    );
    let mut out = vec![0.0; 3 * m];
    for (i, row) in out.chunks_exact_mut(3).enumerate() {
        row.copy_from_slice(&[cols[(i, 0)], cols[(i, 1)], cols[(i, 2)]]);
    }
    out
}

/// A point's share of the merit function at stretch gap S(F) − s: (V Ψ, V ‖gap‖₁, ‖gap‖_F).
fn merit_parts(v: f64, psi: f64, gap: &Vec6) -> (f64, f64, f64) {
    (v * psi, v * gap.abs().sum(), from_six(gap).norm())
}

/// The smallest line-search step tried (2⁻²⁰): below it the step is taken as it is.
const MIN_STEP: f64 = 1e-6;

fn to_identity() -> Vec6 {
    Vec6::new(1.0, 1.0, 1.0, 0.0, 0.0, 0.0)
}

/// y = A x (one thread: these are the step's small products).
fn mul(a: faer::MatRef<'_, f64>, x: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; a.nrows()];
    gemv_seq(a, x, &mut y);
    y
}

/// xᵀ M x.
fn quad(m: &Mat<f64>, x: &[f64]) -> f64 {
    dot(x, &mul(m.as_ref(), x))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::Material;
    use crate::subspace::SkinningBasis;

    /// A bar clamped at x = 0 in an LBS subspace of three weights that vanish there, every tet
    /// a cubature point, E contrast 1e3 along the bar.
    fn reduced_bar(cells: [usize; 3]) -> MixedSim {
        reduced_bar_as(cells, false, Formulation::Mixed)
    }

    /// [`reduced_bar`]; `dense`: the same basis as an explicit matrix, which hides its
    /// componentwise structure from the step.
    fn reduced_bar_as(cells: [usize; 3], dense: bool, formulation: Formulation) -> MixedSim {
        let mesh = crate::mesh::generate::box_mesh([1.0, 0.2, 0.14], cells).unwrap();
        // Weights that vanish at x = 0 and whose products with [X; 1] are independent (powers
        // of x would repeat: x·x = x²·1, a singular mass matrix).
        let weights = Mat::<f64>::from_fn(mesh.num_vertices(), 3, |v, j| {
            let x = mesh.vertices[v][0];
            [x, (3.0 * x).sin() / 3.0, 1.0 - (2.0 * x).cos()][j]
        });
        let skinning = SkinningBasis::new(mesh.vertices.clone(), &weights);
        let basis: Arc<dyn Subspace> = if dense {
            Arc::new(crate::subspace::DenseBasis {
                columns: skinning.to_dense(),
            })
        } else {
            Arc::new(skinning)
        };
        let geom = ElementGeometry::new(&mesh).unwrap();
        let lame: Vec<Lame> = (0..mesh.num_tets())
            .map(|t| {
                let x = mesh.tets[t]
                    .iter()
                    .map(|&v| mesh.vertices[v as usize][0])
                    .sum::<f64>()
                    / 4.0;
                Material {
                    youngs: if x < 0.3 { 1e8 } else { 1e5 },
                    poisson: 0.0,
                    density: 1000.0,
                }
                .lame()
            })
            .collect();
        let per_tet = crate::cubature::Clusters::per_tet(mesh.num_tets());
        let avg = per_tet.averaging_operator(&geom.volume).unwrap();
        let cubature = Cubature::new(&mesh, &geom, basis.as_ref(), &avg, &lame).unwrap();
        let config = SimConfig {
            dt: 0.02,
            gravity: [0.0, -9.81, 0.0],
            newton_tol: 1e-13,
            max_newton_iters: 100,
            ..SimConfig::default()
        };
        let density = vec![1000.0; mesh.num_tets()];
        let mut sim = MixedSim::new(
            &mesh,
            EnergyModel::Arap,
            &density,
            basis,
            cubature,
            None,
            None,
            formulation,
            config,
        )
        .unwrap();
        // The exact system, which the assembly tests compare with the dense form's.
        sim.set_hessian(MixedHessian::Exact).unwrap();
        sim
    }

    /// Σ V_c G_cᵀ Q_c G_c (no mass, lower triangle) for the points of `x` at F_c = R_c (I +
    /// `strain`): the exact form from each point's ∂S/∂F, and the incremental one, both
    /// through the pair blocks as the step forms them.
    fn both_systems(
        model: EnergyModel,
        x: &Mat<f64>,
        rotations: &[Matrix3<f64>],
        strain: &Matrix3<f64>,
        lame: Lame,
    ) -> (Mat<f64>, Mat<f64>) {
        let (kh, p) = (x.nrows(), rotations.len());
        let volume = |c: usize| 0.5 + 0.1 * c as f64;
        let mut y = vec![0.0; 18 * kh * p];
        let mut w = vec![0.0; 9 * kh * p];
        let lambda = if model == EnergyModel::Arap {
            0.0
        } else {
            lame.lambda
        };
        let sets = if lambda > 0.0 { 2 } else { 1 };
        for (c, rot) in rotations.iter().enumerate() {
            let f = rot * (Matrix3::identity() + strain);
            let mut r = *rot;
            let (s_f, jac) = stretch_and_jacobian_near(&f, &mut r).unwrap();
            let (_, _, h6) = energy_on_stretch(model, lame, &s_f).unwrap();
            let factor = jac.transpose() * psd_factor(&h6).unwrap();
            let block = &mut y[18 * kh * c..18 * kh * (c + 1)];
            scalar_point_block(x, c, factor.as_slice(), volume(c), block);
            let weights = [(lame.mu * volume(c)).sqrt(), (lambda * volume(c)).sqrt()];
            let used = &mut w[..3 * (1 + sets) * kh * p];
            incremental_point_columns(x, c, &r, &s_f, &weights[..sets], used, c, p);
        }
        let mut exact_blocks = Mat::<f64>::zeros(kh, 6 * kh);
        accumulate_pair_blocks(
            exact_blocks.as_mut(),
            x.as_ref(),
            faer::MatRef::from_column_major_slice(&y, 6 * kh, 3 * p),
        );
        let mut incremental_blocks = Mat::<f64>::zeros(kh, 7 * kh);
        accumulate_incremental_blocks(
            incremental_blocks.as_mut(),
            faer::MatRef::from_column_major_slice(
                &w[..3 * (1 + sets) * kh * p],
                kh,
                3 * (1 + sets) * p,
            ),
            p,
            lambda > 0.0,
        );
        add_shared_laplacian(&mut incremental_blocks);
        let lower = |blocks: &Mat<f64>| {
            let mut hess = Mat::<f64>::zeros(3 * kh, 3 * kh);
            add_pair_blocks(&mut hess, blocks);
            Mat::<f64>::from_fn(
                3 * kh,
                3 * kh,
                |i, j| if i >= j { hess[(i, j)] } else { 0.0 },
            )
        };
        (lower(&exact_blocks), lower(&incremental_blocks))
    }

    fn test_rotations(p: usize) -> Vec<Matrix3<f64>> {
        (0..p)
            .map(|c| {
                let axis = nalgebra::Vector3::new(1.0, 0.3 * c as f64, -0.5);
                *nalgebra::Rotation3::from_axis_angle(
                    &nalgebra::Unit::new_normalize(axis),
                    0.4 + 0.7 * c as f64,
                )
                .matrix()
            })
            .collect()
    }

    /// A strain of a few percent, no two principal stretches equal.
    fn test_strain() -> Matrix3<f64> {
        Matrix3::new(0.08, 0.02, 0.0, 0.02, -0.05, 0.01, 0.0, 0.01, 0.03)
    }

    /// The incremental system (a Laplacian the diagonal component blocks share plus one outer
    /// product per component pair, two with λ) is the exact one at unstretched points, for
    /// ARAP and corotational (ν = 0.3), at arbitrary rotations; at a strain of a few percent
    /// it differs by about 9 %, not more.
    #[test]
    fn the_incremental_system_is_the_exact_one_at_unstretched_points() {
        let (kh, p) = (5, 7);
        let x = Mat::<f64>::from_fn(kh, 3 * p, |j, col| ((7 * j + 3 * col) as f64 * 0.37).sin());
        let rotations = test_rotations(p);
        let lame = Material {
            youngs: 1e5,
            poisson: 0.3,
            density: 1000.0,
        }
        .lame();
        for model in [EnergyModel::Arap, EnergyModel::Corotational] {
            let (exact, inc) = both_systems(model, &x, &rotations, &Matrix3::zeros(), lame);
            let diff = (&exact - &inc).norm_max() / exact.norm_max();
            assert!(diff <= 1e-10, "{model:?}: {diff:e}");
            let (exact, inc) = both_systems(model, &x, &rotations, &test_strain(), lame);
            let diff = (&exact - &inc).norm_max() / exact.norm_max();
            // Measured 0.085 (ARAP) and 0.087 (corotational).
            assert!((0.04..0.2).contains(&diff), "{model:?}: {diff:e}");
        }
    }

    /// What lets stiff parts turn: at a stretched point the system charges nothing along the
    /// rotations of F (dF = [ω]× F), in the exact and in the incremental form alike, while a
    /// stretch direction keeps its stiffness. (With the scalar map ĝ = I the 9 × 9 system is
    /// V·Q on vec F itself.) The cheaper form with ∂S/∂F frozen at S = I, dS = sym(Rᵀ dF),
    /// charges these rotations (μ‖[ω']× S − S[ω']×‖²): at a contrast of 1e12 that locked the
    /// stiff part of the pendulum bar (it turned 8° where full space turns 74°).
    #[test]
    fn the_incremental_system_charges_nothing_for_rotating_a_stretched_point() {
        let x = Mat::<f64>::identity(3, 3);
        let rotation = test_rotations(2)[1];
        let lame = Material {
            youngs: 1e5,
            poisson: 0.3,
            density: 1000.0,
        }
        .lame();
        let f = rotation * (Matrix3::identity() + test_strain());
        for model in [EnergyModel::Arap, EnergyModel::Corotational] {
            let (exact, inc) = both_systems(model, &x, &[rotation], &test_strain(), lame);
            for (name, lower) in [("exact", exact), ("incremental", inc)] {
                let q = Mat::<f64>::from_fn(9, 9, |i, j| lower[(i.max(j), i.min(j))]);
                let apply = |d: &Matrix3<f64>| {
                    let v = faer::Col::<f64>::from_fn(9, |i| d[(i % 3, i / 3)]);
                    (&q * &v).norm_l2() / (q.norm_l2() * v.norm_l2())
                };
                for omega in [[1.0, 0.0, 0.0], [0.2, -1.0, 0.4], [0.0, 0.3, 1.0]] {
                    let w = nalgebra::Vector3::from(omega).cross_matrix();
                    let along = apply(&(w * f));
                    // Roundoff: 4e-17 to 9e-17 measured.
                    assert!(along <= 1e-15, "{model:?} {name}: {along:e}");
                }
                let stretch =
                    apply(&(rotation * Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)));
                // Measured 0.36 to 0.52.
                assert!(stretch >= 0.2, "{model:?} {name}: {stretch:e}");
            }
        }
    }

    /// Both system matrices converge to the same implicit Euler step (the right-hand side is
    /// exact either way): 15 steps of the stiff-contrast bar, each solved to 1e-13, agree to
    /// 1e-9 of the motion, every step converged.
    #[test]
    fn the_incremental_step_converges_to_the_exact_one() {
        let mut exact = reduced_bar([6, 2, 2]);
        let mut inc = reduced_bar([6, 2, 2]);
        inc.set_hessian(MixedHessian::Incremental).unwrap();
        assert_eq!(inc.hessian(), MixedHessian::Incremental);
        for sim in [&mut exact, &mut inc] {
            sim.config.dt = 0.05;
        }
        let mut iterations = [0, 0];
        for _ in 0..15 {
            for (sim, count) in [&mut exact, &mut inc].into_iter().zip(&mut iterations) {
                let stats = sim.step().unwrap();
                assert!(stats.converged, "{stats:?}");
                *count += stats.iterations;
            }
        }
        let scale = exact.z.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let diff = exact
            .z
            .iter()
            .zip(&inc.z)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(scale > 1e-3, "the bar moved: {scale}");
        assert!(
            diff <= 1e-9 * scale,
            "{diff:e} of {scale:e}; iterations {iterations:?}"
        );
    }

    /// Under the incremental system the points stiffer than 10 × the softest (the bar's
    /// E = 1e8 part against 1e5) keep the exact form, and so do corotational points with a
    /// negative λ; the soft ones take the incremental form.
    #[test]
    fn stiff_points_keep_the_exact_form() {
        let mut sim = reduced_bar([6, 2, 2]);
        sim.set_hessian(MixedHessian::Auto).unwrap();
        let inc = &sim.split;
        let mu = |c: &usize| sim.cubature.lame[*c].mu;
        let soft = Material {
            youngs: 1e5,
            poisson: 0.0,
            density: 1000.0,
        }
        .lame()
        .mu;
        assert!(!inc.exact.is_empty() && !inc.incremental.is_empty());
        assert!(inc.exact.iter().all(|c| mu(c) > 100.0 * soft));
        assert!(
            inc.incremental
                .iter()
                .all(|c| (mu(c) / soft - 1.0).abs() < 1e-12)
        );
        assert_eq!(inc.exact.len() + inc.incremental.len(), sim.num_points());
        let mut auxetic = reduced_bar([6, 2, 2]);
        auxetic.energy = EnergyModel::Corotational;
        for l in &mut auxetic.cubature.lame {
            *l = Material {
                youngs: 1e5,
                poisson: -0.2,
                density: 1000.0,
            }
            .lame();
        }
        auxetic.set_hessian(MixedHessian::Auto).unwrap();
        let inc = &auxetic.split;
        assert!(inc.incremental.is_empty() && !inc.has_lambda);
        assert_eq!(auxetic.hessian(), MixedHessian::Exact);
    }

    /// The incremental form is refused, naming the parameter, where it does not apply: an
    /// energy not quadratic in the stretch, a basis without componentwise structure.
    #[test]
    fn the_incremental_form_is_refused_where_it_does_not_apply() {
        let mut dense = reduced_bar_as([3, 1, 1], true, Formulation::Mixed);
        let err = dense.set_hessian(MixedHessian::Incremental).unwrap_err();
        assert!(err.to_string().contains("solve.mfem_hessian"), "{err}");
        // `auto` (the default) keeps the exact form there, and takes the incremental one
        // where it applies.
        dense.set_hessian(MixedHessian::Auto).unwrap();
        assert_eq!(dense.hessian(), MixedHessian::Exact);
        let mut componentwise = reduced_bar([3, 1, 1]);
        componentwise.set_hessian(MixedHessian::Auto).unwrap();
        assert_eq!(componentwise.hessian(), MixedHessian::Incremental);
        let mut neo = reduced_bar([3, 1, 1]);
        neo.energy = EnergyModel::StableNeoHookean;
        let err = neo.set_hessian(MixedHessian::Incremental).unwrap_err();
        assert!(err.to_string().contains("solve.mfem_hessian"), "{err}");
        assert_eq!(neo.hessian(), MixedHessian::Exact);
        // The standard formulation has no stretch: nothing to choose, and no error.
        let mut standard = reduced_bar_as([3, 1, 1], false, Formulation::Standard);
        standard.set_hessian(MixedHessian::Incremental).unwrap();
        assert_eq!(standard.hessian(), MixedHessian::Exact);
    }

    /// The componentwise assembly (3 × 3 blocks of Q_c on the scalar maps) and the dense one
    /// (A Aᵀ on the full G) build the same step: 30 steps of both formulations, two SQP or
    /// Newton iterations each (unconverged, so each iteration's system counts), agree to
    /// roundoff of the motion.
    #[test]
    fn the_componentwise_assembly_equals_the_dense_one() {
        for formulation in [Formulation::Mixed, Formulation::Standard] {
            let mut sims = [false, true].map(|dense| {
                let mut sim = reduced_bar_as([6, 2, 2], dense, formulation);
                sim.config.max_newton_iters = 2;
                sim.config.dt = 0.05;
                sim
            });
            assert!(matches!(sims[0].cubature.map, PointMap::Scalar { .. }));
            assert!(matches!(sims[1].cubature.map, PointMap::Dense { .. }));
            // The scalar maps, written out, are the dense form's G.
            let (gs, gd) = (sims[0].cubature.dense_map(), sims[1].cubature.dense_map());
            let diff = (&gs - &gd).norm_max();
            assert!(diff <= 1e-12 * gd.norm_max(), "{diff}");
            let mut worst = 0.0f64;
            let mut scale = 0.0f64;
            for _ in 0..30 {
                // Each step from the same state (the first run's), so that what is compared
                // is one step's assembly and solve, not roundoff grown over many steps.
                let [a, b] = &mut sims;
                b.z.clone_from(&a.z);
                b.zdot.clone_from(&a.zdot);
                b.stretch.clone_from(&a.stretch);
                b.rotation.clone_from(&a.rotation);
                let change = |sim: &mut MixedSim| {
                    let before = sim.z.clone();
                    sim.step().unwrap();
                    sim.z
                        .iter()
                        .zip(&before)
                        .map(|(x, y)| x - y)
                        .collect::<Vec<f64>>()
                };
                let (da, db) = (change(a), change(b));
                scale = scale.max(quad(&a.mass_r, &da).sqrt());
                let d: Vec<f64> = da.iter().zip(&db).map(|(x, y)| x - y).collect();
                worst = worst.max(quad(&a.mass_r, &d).sqrt());
            }
            // The systems agree to roundoff (the next test); their condition number reaches
            // 1e10 here (see the KKT test). Measured 1.7e-8 (mixed) and 1.5e-9 (standard) of
            // the largest step.
            assert!(
                worst <= 5e-8 * scale,
                "{formulation:?}: {worst:e} of {scale:e}"
            );
        }
    }

    /// c₁M + Σ V_c G_cᵀ Q_c G_c from the scalar maps' 3 × 3 blocks equals the dense rank
    /// update A Aᵀ, entry by entry, for rank-6 and rank-9 factors of random points.
    #[test]
    fn the_componentwise_system_equals_the_dense_rank_update() {
        let sim = reduced_bar_as([6, 2, 2], false, Formulation::Mixed);
        let PointMap::Scalar { x, .. } = &sim.cubature.map else {
            panic!("a skinning basis is componentwise");
        };
        let (k, p, kh) = (sim.dim(), sim.num_points(), x.nrows());
        let g = sim.cubature.dense_map();
        let mut rng = crate::rng::SplitMix64(7);
        for r in [6, 9] {
            let mut a = vec![0.0; k * r * p];
            let mut y = vec![0.0; 18 * kh * p];
            for c in 0..p {
                let l: Vec<f64> = (0..9 * r).map(|_| rng.next_f64() - 0.5).collect();
                let v = sim.cubature.volume[c];
                // A_c = √V G_cᵀ L, from the dense G.
                for t in 0..r {
                    for i in 0..k {
                        a[k * r * c + k * t + i] = v.sqrt()
                            * (0..9)
                                .map(|e| g[(9 * c + e, i)] * l[9 * t + e])
                                .sum::<f64>();
                    }
                }
                scalar_point_block(x, c, &l, v, &mut y[18 * kh * c..18 * kh * (c + 1)]);
            }
            let dense = c1_mass_plus_aat(
                &sim.mass_r,
                3.0,
                faer::MatRef::from_column_major_slice(&a, k, r * p),
            );
            let blocks = c1_mass_plus_blocks(
                &sim.mass_r,
                3.0,
                x.as_ref(),
                faer::MatRef::from_column_major_slice(&y, 6 * kh, 3 * p),
            );
            let top = (0..k)
                .flat_map(|j| (j..k).map(move |i| (i, j)))
                .map(|(i, j)| dense[(i, j)].abs())
                .fold(0.0, f64::max);
            for j in 0..k {
                for i in j..k {
                    let d = (dense[(i, j)] - blocks[(i, j)]).abs();
                    // Measured 1.7e-16 of the largest entry for both ranks.
                    assert!(d <= 1e-15 * top, "rank {r}, ({i}, {j}): {d:e} of {top:e}");
                }
            }
        }
    }

    /// After a converged step the KKT conditions of min E_I(z) + Σ V_c Ψ(s_c) s.t.
    /// S(F_c(z)) = s_c hold in the subspace (not only with the full basis): stationarity in s
    /// gives λ_c = ∇Ψ(s_c), and stationarity in z is ∇E_I(z) + Σ V_c G_cᵀ J_cᵀ λ_c = 0; the
    /// constraints are met. Checked against the size of the terms that cancel.
    #[test]
    fn a_converged_step_meets_the_kkt_conditions_in_the_subspace() {
        let mut sim = reduced_bar([6, 2, 2]);
        let g = sim.cubature.dense_map();
        for step in 0..12 {
            let (z_n, v_n) = (sim.z.clone(), sim.zdot.clone());
            let stats = sim.step().unwrap();
            assert!(stats.converged, "step {step}: {stats:?}");
            let h = sim.config.dt;
            let k = sim.dim();
            let d: Vec<f64> = (0..k)
                .map(|i| (sim.z[i] - z_n[i] - h * v_n[i]) / (h * h))
                .collect();
            let md = mul(sim.mass_r.as_ref(), &d);
            let mut r: Vec<f64> = (0..k).map(|i| md[i] - sim.f_r[i]).collect();
            let mut scale = r.iter().map(|x| x.abs()).fold(0.0, f64::max);
            let grads = sim.gradients(&sim.z);
            let mut gap = 0.0f64;
            for c in 0..sim.num_points() {
                let f = Matrix3::from_column_slice(&grads[9 * c..9 * c + 9]);
                let mut rot = sim.rotation[c];
                let (s_f, jac) = stretch_and_jacobian_near(&f, &mut rot).unwrap();
                gap = gap.max((s_f - sim.stretch[c]).amax());
                let (_, g6, _) =
                    energy_on_stretch(sim.energy, sim.cubature.lame[c], &sim.stretch[c]).unwrap();
                let pf = jac.transpose() * g6 * sim.cubature.volume[c];
                for i in 0..k {
                    let term: f64 = (0..9).map(|l| g[(9 * c + l, i)] * pf[l]).sum();
                    r[i] += term;
                    scale = scale.max(term.abs());
                }
            }
            let residual = r.iter().map(|x| x.abs()).fold(0.0, f64::max);
            assert!(
                residual <= 1e-8 * scale,
                "step {step}: {residual:e} of {scale:e}"
            );
            assert!(gap <= 1e-10, "step {step}: constraint gap {gap:e}");
        }
    }

    /// One SQP iteration's point-by-point elimination equals the direct solve of the whole
    /// linearized KKT system (dz, ds and the multipliers, dense) at the same state: the step
    /// with one iteration, a full line-search step, moves by exactly that (dz, ds).
    #[test]
    fn the_eliminated_sqp_step_solves_the_full_kkt_system() {
        let mut sim = reduced_bar([6, 1, 1]);
        sim.config.max_newton_iters = 1;
        for _ in 0..5 {
            sim.step().unwrap();
        }
        let (k, p, h) = (sim.dim(), sim.num_points(), sim.config.dt);
        let g = sim.cubature.dense_map();
        let (z_n, s_n, r_n) = (sim.z.clone(), sim.stretch.clone(), sim.rotation.clone());
        let y: Vec<f64> = (0..k).map(|i| z_n[i] + h * sim.zdot[i]).collect();
        // The QP at (z_n, s_n), where the step starts: unknowns dz (k), ds (6p), λ (6p); the
        // inertia's gradient there, c₁M(z_n − y), moves to the right-hand side.
        let n = k + 12 * p;
        let mut a = Mat::<f64>::zeros(n, n);
        let mut b = vec![0.0; n];
        let c1 = 1.0 / (h * h);
        for i in 0..k {
            for j in 0..k {
                a[(i, j)] = c1 * sim.mass_r[(i, j)];
            }
            b[i] = sim.f_r[i]
                - (0..k)
                    .map(|j| c1 * sim.mass_r[(i, j)] * (z_n[j] - y[j]))
                    .sum::<f64>();
        }
        let grads = sim.gradients(&z_n);
        for c in 0..p {
            let f = Matrix3::from_column_slice(&grads[9 * c..9 * c + 9]);
            let mut rot = r_n[c];
            let (s_f, jac) = stretch_and_jacobian_near(&f, &mut rot).unwrap();
            let (_, g6, h6) = energy_on_stretch(sim.energy, sim.cubature.lame[c], &s_n[c]).unwrap();
            let v = sim.cubature.volume[c];
            let jg = jac * Mat9k::from_fn(|l, i| g[(9 * c + l, i)], k);
            let (ds0, l0) = (k + 6 * c, k + 6 * p + 6 * c);
            for e in 0..6 {
                for i in 0..k {
                    // z-stationarity: c₁M dz + Σ V Jᵀ λ = f_r; constraint: J dz − ds = s − S.
                    a[(i, l0 + e)] = v * jg[(e, i)];
                    a[(l0 + e, i)] = v * jg[(e, i)];
                }
                for f6 in 0..6 {
                    a[(ds0 + e, ds0 + f6)] = v * h6[(e, f6)];
                }
                a[(ds0 + e, l0 + e)] = -v;
                a[(l0 + e, ds0 + e)] = -v;
                b[ds0 + e] = -v * g6[e];
                b[l0 + e] = v * (s_n[c][e] - s_f[e]);
            }
        }
        let stats = sim.step().unwrap();
        assert_eq!(
            stats.halvings, 0,
            "a full step, so that it moved by (dz, ds)"
        );
        // The step's (dz, ds) and its multipliers λ_c = ∇Ψ(s_c) + H_c ds_c in the whole
        // system: a residual at roundoff of the terms (the condition number, up to 1e10 here,
        // allows forward differences of ~1e-6 between two correct solvers; measured 1.3e-6).
        let mut x = vec![0.0; n];
        for i in 0..k {
            x[i] = sim.z[i] - z_n[i];
        }
        for c in 0..p {
            let ds = sim.stretch[c] - s_n[c];
            let (_, g6, h6) = energy_on_stretch(sim.energy, sim.cubature.lame[c], &s_n[c]).unwrap();
            let lambda = g6 + h6 * ds;
            for e in 0..6 {
                x[k + 6 * c + e] = ds[e];
                x[k + 6 * p + 6 * c + e] = lambda[e];
            }
        }
        let ax = &a * faer::Col::<f64>::from_fn(n, |i| x[i]);
        let mut worst = 0.0f64;
        for i in 0..n {
            let scale: f64 = (0..n).map(|j| (a[(i, j)] * x[j]).abs()).sum::<f64>() + b[i].abs();
            worst = worst.max((ax[i] - b[i]).abs() / scale.max(f64::MIN_POSITIVE));
        }
        // (Measured 5e-11: the factor of H_c carries a shift of 1e-12 of its trace.)
        assert!(
            worst < 2e-10,
            "relative KKT residual of the step: {worst:e}"
        );
        // And the same direction as the dense solve, to the conditioning's allowance.
        let reference = a
            .partial_piv_lu()
            .solve(faer::Col::<f64>::from_fn(n, |i| b[i]));
        let dz_scale = (0..k).map(|i| reference[i].abs()).fold(0.0, f64::max);
        for i in 0..k {
            assert!(
                (x[i] - reference[i]).abs() <= 1e-5 * dz_scale,
                "dz[{i}]: {} vs {}",
                x[i],
                reference[i]
            );
        }
    }

    /// A 9 × k row block, built column by column.
    struct Mat9k;
    impl Mat9k {
        fn from_fn(f: impl Fn(usize, usize) -> f64, k: usize) -> nalgebra::DMatrix<f64> {
            nalgebra::DMatrix::from_fn(9, k, f)
        }
    }
}
