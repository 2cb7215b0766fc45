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

use super::SimConfig;
use super::full::dot;
use super::gradient_map::GradientMap;
use super::input::check_vector;
use super::stretch::{
    Mat6, Vec6, energy_on_stretch, from_six, psi_on_stretch, stretch_and_jacobian, stretch_of,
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
    pub g: Mat<f64>,
    /// Gᵀ (k × 9P), for the step's rank updates (a point's columns contiguous).
    pub gt: Mat<f64>,
    pub volume: Vec<f64>,
    pub lame: Vec<Lame>,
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
        // The same per-point maps the reduced integrator uses, in their dense form, stacked.
        let map = GradientMap::dense(mesh, geom, basis, avg);
        let mut g = Mat::<f64>::zeros(9 * p, k);
        for (block, &(lo, hi)) in map.dense_blocks().iter().zip(&map.ranges) {
            g.subrows_mut(9 * lo, 9 * (hi - lo)).copy_from(block);
        }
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
            gt: g.transpose().to_owned(),
            g,
            volume: avg.totals.clone(),
            lame,
        })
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
    pub time: f64,
}

/// What a point adds to the step's system: its 9 × 9 block Q and 9-vector q (G_cᵀ Q G_c and
/// G_cᵀ q enter, weighted by the volume), the constraint value S_c and ∂s/∂F for the update.
struct PointTerms {
    /// Q = L Lᵀ: L's first `rank` columns.
    factor: SMatrix<f64, 9, 9>,
    rank: usize,
    q_vec: SVector<f64, 9>,
    stretch: Vec6,
    jacobian: SMatrix<f64, 6, 9>,
    hessian6: Mat6,
    gradient6: Vec6,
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
        if cubature.g.ncols() != k || cubature.g.nrows() != 9 * cubature.num_points() {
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
            time: 0.0,
        })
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
        let mut out = mul(self.cubature.g.as_ref(), z);
        for f in out.chunks_exact_mut(9) {
            f[0] += 1.0;
            f[4] += 1.0;
            f[8] += 1.0;
        }
        out
    }

    /// E_I(z) − f_rᵀz (the inertial part of the step's objective).
    fn inertia(&self, z: &[f64], y: &[f64], z_n: &[f64]) -> f64 {
        let h = self.config.dt;
        let (a, b): (Vec<f64>, Vec<f64>) = z
            .iter()
            .zip(y.iter().zip(z_n))
            .map(|(z, (y, zn))| (z - y, z - zn))
            .unzip();
        0.5 / (h * h) * quad(&self.mass_r, &a)
            + 0.5 * self.config.rayleigh_alpha / h * quad(&self.mass_r, &b)
            - dot(&self.f_r, z)
    }

    fn point_terms(&self, c: usize, f: &[f64], s: &Vec6) -> Result<PointTerms> {
        let fm = Matrix3::from_column_slice(f);
        let l = self.cubature.lame[c];
        match self.formulation {
            Formulation::Standard => {
                let (_, p) = self
                    .energy
                    .density_and_stress(&fm, l)
                    .ok_or_else(|| bad_point(c))?;
                let h = self
                    .energy
                    .hessian(&fm, l, true)
                    .ok_or_else(|| bad_point(c))?;
                Ok(PointTerms {
                    factor: psd_factor(&h).ok_or_else(|| bad_point(c))?,
                    rank: 9,
                    q_vec: SVector::<f64, 9>::from_column_slice(p.as_slice()),
                    stretch: Vec6::zeros(),
                    jacobian: SMatrix::zeros(),
                    hessian6: Mat6::zeros(),
                    gradient6: Vec6::zeros(),
                })
            }
            Formulation::Mixed => {
                let (s_f, jac) = stretch_and_jacobian(&fm).ok_or_else(|| bad_point(c))?;
                let (_, g6, h6) =
                    energy_on_stretch(self.energy, l, s).ok_or_else(|| bad_point(c))?;
                let q_vec = jac.transpose() * (g6 + h6 * (s_f - s));
                let l6 = psd_factor(&h6).ok_or_else(|| bad_point(c))?;
                let mut factor = SMatrix::<f64, 9, 9>::zeros();
                factor
                    .fixed_view_mut::<9, 6>(0, 0)
                    .copy_from(&(jac.transpose() * l6));
                Ok(PointTerms {
                    factor,
                    rank: 6,
                    q_vec,
                    stretch: s_f,
                    jacobian: jac,
                    hessian6: h6,
                    gradient6: g6,
                })
            }
        }
    }

    /// At coordinates z and stretches s, per point in parallel: Σ V_c Ψ (of F_c, standard; of
    /// s_c, mixed), Σ V_c ‖S(F_c) − s_c‖₁ and max_c ‖S(F_c) − s_c‖_F (both 0 for standard).
    fn evaluate(&self, z: &[f64], s: &[Vec6]) -> Result<(f64, f64, f64)> {
        let grads = self.gradients(z);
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
                        let gap = stretch_of(&fm).ok_or_else(|| bad_point(c))? - s[c];
                        let psi =
                            psi_on_stretch(self.energy, l, &s[c]).ok_or_else(|| bad_point(c))?;
                        (v * psi, v * gap.abs().sum(), from_six(&gap).norm())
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
    pub fn step(&mut self) -> Result<MixedStepStats> {
        let (h, k) = (self.config.dt, self.dim());
        let c1 = 1.0 / (h * h) + self.config.rayleigh_alpha / h;
        let z_n = self.z.clone();
        let y: Vec<f64> = z_n.iter().zip(&self.zdot).map(|(z, v)| z + h * v).collect();
        let mut z = y.clone();
        let mut s = self.stretch.clone();
        let mut stats = MixedStepStats {
            iterations: 0,
            converged: false,
            constraint_residual: 0.0,
            halvings: 0,
        };
        let p = self.num_points();
        let mut last_parts: Option<(f64, f64, f64)> = None;
        for _ in 0..self.config.max_newton_iters {
            stats.iterations += 1;
            let grads = self.gradients(&z);
            let terms: Vec<PointTerms> = (0..p)
                .into_par_iter()
                .map(|c| self.point_terms(c, &grads[9 * c..9 * c + 9], &s[c]))
                .collect::<Result<_>>()?;
            // Q_c = L_c L_cᵀ (rank r: 6 for the mixed step's Dᵀ H₆ D, 9 for Newton), so
            // Σ V_c G_cᵀ Q_c G_c = A Aᵀ with A's columns √V_c G_cᵀ L_c (k each): one rank-rP
            // update of the lower triangle, which is all the Cholesky factorization reads.
            let g = &self.cubature.g;
            let gt = &self.cubature.gt;
            let r = terms.first().map_or(0, |t| t.rank);
            let mut a = Mat::<f64>::zeros(k, r * p);
            let mut qv = vec![0.0; 9 * p];
            for (c, t) in terms.iter().enumerate() {
                let vol = self.cubature.volume[c];
                for i in 0..9 {
                    qv[9 * c + i] = vol * t.q_vec[i];
                }
                let root = vol.sqrt();
                for i in 0..r {
                    let mut col = a.col_mut(r * c + i);
                    for l in 0..9 {
                        let coef = root * t.factor[(l, i)];
                        if coef != 0.0 {
                            let src = gt.col(9 * c + l);
                            for j in 0..k {
                                col[j] += coef * src[j];
                            }
                        }
                    }
                }
            }
            let mut hess = &self.mass_r * c1;
            faer::linalg::matmul::triangular::matmul(
                hess.as_mut(),
                faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
                Accum::Add,
                a.as_ref(),
                faer::linalg::matmul::triangular::BlockStructure::Rectangular,
                a.transpose(),
                faer::linalg::matmul::triangular::BlockStructure::Rectangular,
                1.0,
                Par::rayon(0),
            );
            let mut rhs: Vec<f64> = {
                let d: Vec<f64> = (0..k)
                    .map(|i| {
                        (z[i] - y[i]) / (h * h) + self.config.rayleigh_alpha / h * (z[i] - z_n[i])
                    })
                    .collect();
                let md = mul(self.mass_r.as_ref(), &d);
                (0..k).map(|i| self.f_r[i] - md[i]).collect()
            };
            let gq = mul(g.transpose(), &qv);
            for (r, x) in rhs.iter_mut().zip(&gq) {
                *r -= x;
            }
            let llt = hess.llt(faer::Side::Lower).map_err(|_| {
                Error::Solver("the mixed step's system is not positive definite".into())
            })?;
            let dz_col = llt.solve(faer::Col::<f64>::from_fn(k, |i| rhs[i]));
            let dz: Vec<f64> = (0..k).map(|i| dz_col[i]).collect();
            // ds_c = S_c − s_c + J_c dz, and the multipliers λ_c = ∇Ψ(s_c) + H_c ds_c.
            let mut ds = vec![Vec6::zeros(); p];
            let mut rho = 0.0f64;
            if self.formulation == Formulation::Mixed {
                let gdz = mul(g.as_ref(), &dz);
                for (c, t) in terms.iter().enumerate() {
                    let gd = SVector::<f64, 9>::from_column_slice(&gdz[9 * c..9 * c + 9]);
                    ds[c] = t.stretch - s[c] + t.jacobian * gd;
                    let lambda = t.gradient6 + t.hessian6 * ds[c];
                    rho = rho.max(lambda.amax());
                }
                rho *= 2.0;
            }
            // Backtracking on the merit function (the step's energy, for standard).
            let merit = |z: &[f64], (elastic, gap, _): (f64, f64, f64)| {
                self.inertia(z, &y, &z_n) + elastic + rho * gap
            };
            // φ₀'s parts are the last accepted trial's (the same z and s), or computed once.
            let start = match last_parts {
                Some(p) => p,
                None => self.evaluate(&z, &s)?,
            };
            let phi0 = merit(&z, start);
            let mut residual;
            let mut alpha = 1.0;
            let (mut z_try, mut s_try);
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
                let parts = self.evaluate(&z_try, &s_try);
                residual = parts.as_ref().map_or(f64::INFINITY, |p| p.2);
                last_parts = parts.as_ref().ok().copied();
                if matches!(parts, Ok(p) if merit(&z_try, p) <= phi0) || alpha < MIN_STEP {
                    break;
                }
                alpha *= 0.5;
                stats.halvings += 1;
            }
            z = z_try;
            s = s_try;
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
