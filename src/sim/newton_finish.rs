//! A Newton finish for the reduced local-global step, for scenes where local-global converges
//! linearly at a rate near 1 (stiff material against little inertia: the 152k-tet block stopped
//! every step at the 30-iteration cap).
//!
//! In modal coordinates w the reduced step minimizes
//!
//!   Φ(w) = ½wᵀDw − (D w_b)ᵀw − Σ_c 2W_c (Σσ(F̄_c) − tr F̄_c),   F̄_c = I + X_c w (+ the rig's S_J p),
//!
//! (D = TᵀAT diagonal, w_b = D⁻¹b the global step's constant part, X_c the cluster's rows of the
//! map S T, σ the signed singular values), whose gradient is ∇Φ = D(w − G(w)) with G one
//! local-global iteration: the fixed-point residual local-global stops on is D⁻¹∇Φ. Its
//! Hessian is D − Σ_c 2W_c X_cᵀ (∂R/∂F) X_c, and ∂R/∂F = Σ_{i<j} λ_ij t_ij t_ijᵀ with the twist
//! directions t_ij = U (e_i e_jᵀ − e_j e_iᵀ) Vᵀ/√2 (F = UΣVᵀ) and λ_ij = 2/(σ_i + σ_j). The finish
//! takes every λ_ij = 1, their value at rest: then ∂R/∂F becomes the projector onto the
//! rotations' tangent space {R[ω]×}, spanned by the orthonormal t_k = vec(R[e_k]×)/√2, which
//! needs R alone (the polar rotation, warm-started, not an SVD). It is exact for unstretched
//! clusters and off by |λ_ij − 1| ≈ the strain otherwise, so the iteration converges at a rate
//! of about the clusters' strain (quadratically as they approach rest), and it is a positive
//! definite approximation: the projector is ⪯ I, and D − Σ 2W_c X_cᵀX_c ⪰ c₁I because the
//! per-tet quadratic ½zᵀL_r z bounds the clusters' stiffness-weighted means (Jensen). So
//! H = D − U Uᵀ (U: k × 3r, columns √(2W_c) X_cᵀ t_k) factors by Cholesky, and its step is a
//! descent direction, checked by a backtracking line search on Φ. An iteration costs a k × k
//! rank-3r update and a factorization, ~10 local-global iterations.
//!
//! With linear cluster rotations ([`super::rotation_field`]) each cluster's energy is the
//! minimum over R and Θ, fitted to convergence at every w (so Φ is that minimum and ∇Φ the
//! local step's residuals, by the envelope theorem). For R held, the minimum over Θ is exactly
//! quadratic in the moments F¹: −2W Σ_jl Ĉ⁺_jl ω_j·ω_l with ω_j = axial(skew(RᵀF¹_j)), which
//! adds the rank-≤9 term W Σ_p Σ_m μ_m (Σ_j v_mj ⟨F¹_j, R[e_p]×⟩)² (Ĉ⁺ = Σ_m μ_m v_m v_mᵀ) to
//! the mean's twist term; R's own coupling to Θ is left out as R's curvature is. It stays
//! positive definite by the same argument: the cluster's constant-plus-linear least-squares fit
//! of its tets' skew gradients carries no more than the tets themselves (Bessel). 12 columns
//! of U per cluster instead of 3.

use super::gradient_map::GradientMap;
use super::rotation_field::{self, ClusterFit};
use crate::error::{Error, Result};
use crate::linalg::dense::SpdSolver;
use crate::linalg::small::polar_rotation_near;
use faer::{Accum, Mat, Par};
use nalgebra::Matrix3;

/// The step's objective Φ in modal coordinates (see the module notes).
pub struct ClusterObjective<'a> {
    pub map: &'a GradientMap,
    /// W_c = Σ_{t∈c} V_t μ_t.
    pub weights: &'a [f64],
    /// The rig's share of every cluster's gradient (9r), when rigged.
    pub offsets: Option<&'a [f64]>,
    /// diag D, one entry per coordinate of w.
    pub d: &'a [f64],
    /// w_b = D⁻¹b.
    pub w_b: &'a [f64],
    /// With linear cluster rotations: per cluster Ĉ⁺ and Ĉ (column-major); the map then has
    /// [`super::rotation_field::ROWS`] rows per cluster.
    pub linear: Option<LinearMoments<'a>>,
}

/// Per cluster Ĉ⁺ and Ĉ (column-major 3×3).
pub type LinearMoments<'a> = (&'a [[f64; 9]], &'a [[f64; 9]]);

/// Φ, ∇Φ and the factor of the projected Hessian at one w, with the clusters' rotations there.
pub struct Linearization {
    pub value: f64,
    pub gradient: Vec<f64>,
    /// U (k × 3r, column-major): H = D − U Uᵀ.
    pub factor: Vec<f64>,
    pub rotations: Vec<Matrix3<f64>>,
    /// The clusters' rotation gradients with linear rotations (empty otherwise).
    pub gradients: Vec<Matrix3<f64>>,
}

/// What one Newton iteration did.
#[derive(Debug, Clone, Copy)]
pub struct NewtonIteration {
    /// ‖D⁻¹∇Φ‖ after the update: the fixed-point residual local-global measures.
    pub residual: f64,
    pub halvings: usize,
    /// The line search found no decrease: w is unchanged.
    pub stalled: bool,
}

impl ClusterObjective<'_> {
    fn num_clusters(&self) -> usize {
        self.weights.len()
    }

    fn group(&self) -> usize {
        match self.linear {
            Some(_) => rotation_field::ROWS,
            None => 1,
        }
    }

    /// Every map row's value at w (9 per row, column-major): F̄_c − I, and with linear
    /// rotations the moments after it.
    fn map_rows(&self, w: &[f64]) -> Vec<f64> {
        let mut grads = vec![0.0; 9 * self.num_clusters() * self.group()];
        self.map.apply(w, &mut grads);
        if let Some(off) = self.offsets {
            grads.iter_mut().zip(off).for_each(|(g, o)| *g += o);
        }
        grads
    }

    fn quadratic(&self, w: &[f64]) -> f64 {
        w.iter()
            .zip(self.d.iter().zip(self.w_b))
            .map(|(w, (d, b))| d * w * (0.5 * w - b))
            .sum()
    }

    /// Φ(w), ∇Φ(w) and (`with_factor`) the Hessian's factor U, from each cluster's polar
    /// rotation R_c (Σσ(F̄) = tr(RᵀF̄) for the closest rotation), warm-started at `guess` (and,
    /// with linear rotations, the fit of R_c and Θ_c from `guess` and `guess_gradients`).
    pub fn linearize(
        &self,
        w: &[f64],
        guess: &[Matrix3<f64>],
        guess_gradients: &[Matrix3<f64>],
        with_factor: bool,
    ) -> Result<Linearization> {
        let (k, r, group) = (w.len(), self.num_clusters(), self.group());
        let columns_per_cluster = 3 * group;
        let rows = self.map_rows(w);
        let mut value = self.quadratic(w);
        let mut gradient: Vec<f64> = (0..k).map(|i| self.d[i] * (w[i] - self.w_b[i])).collect();
        let mut factor = if with_factor {
            vec![0.0; k * columns_per_cluster * r]
        } else {
            Vec::new()
        };
        let mut rotations = Vec::with_capacity(r);
        let mut gradients = Vec::new();
        let mut column = vec![0.0; k];
        let scale = std::f64::consts::FRAC_1_SQRT_2;
        for (c, g) in rows.chunks_exact(9 * group).enumerate() {
            let weight = 2.0 * self.weights[c];
            let mut y = [0.0; 9 * rotation_field::ROWS];
            let rot = match self.linear {
                None => {
                    let f = Matrix3::from_column_slice(g) + Matrix3::identity();
                    let rot = polar_rotation_near(&f, &guess[c]).ok_or_else(|| not_finite(c))?;
                    value -= weight * ((rot.transpose() * f).trace() - f.trace());
                    // ∇Φ −= 2W_c X_cᵀ vec(R − I).
                    y[..9]
                        .copy_from_slice(&rotation_field::weighted_residual(&rot, self.weights[c]));
                    rot
                }
                Some((inverse_moment, moment)) => {
                    let moments: &rotation_field::Moments = g.try_into().expect("4 rows");
                    let mut fit = ClusterFit {
                        rotation: guess[c],
                        gradient: guess_gradients[c],
                    };
                    rotation_field::settle_cluster(moments, &inverse_moment[c], &mut fit)
                        .ok_or_else(|| not_finite(c))?;
                    value +=
                        rotation_field::rotation_energy(moments, &moment[c], &fit, self.weights[c]);
                    y = rotation_field::weighted_residuals(&fit, self.weights[c]);
                    gradients.push(fit.gradient);
                    fit.rotation
                }
            };
            for (row, yr) in y[..9 * group].chunks_exact(9).enumerate() {
                self.map
                    .transpose_cluster(group * c + row, yr.try_into().unwrap(), &mut column);
                gradient.iter_mut().zip(&column).for_each(|(g, x)| *g -= x);
            }
            if with_factor {
                let base = k * columns_per_cluster * c;
                // √(2W_c) X_cᵀ vec(R[e_p]×)/√2: the mean's twists.
                for p in 0..3 {
                    let t = rot * axis(p).cross_matrix() * (weight.sqrt() * scale);
                    let col = &mut factor[base + k * p..base + k * (p + 1)];
                    self.map
                        .transpose_cluster(group * c, t.as_slice().try_into().unwrap(), col);
                }
                if let Some((inverse_moment, _)) = self.linear {
                    // √(W μ_m) Σ_j v_mj X¹_jᵀ vec(R[e_p]×): the moments' twists.
                    let eig = nalgebra::SymmetricEigen::new(Matrix3::from_column_slice(
                        &inverse_moment[c],
                    ));
                    for (m, p) in (0..3).flat_map(|m| (0..3).map(move |p| (m, p))) {
                        let mu = eig.eigenvalues[m].max(0.0);
                        let at = base + k * (3 + 3 * m + p);
                        let col = &mut factor[at..at + k];
                        let twist = rot * axis(p).cross_matrix() * (self.weights[c] * mu).sqrt();
                        for j in 0..3 {
                            let v = eig.eigenvectors[(j, m)];
                            let t = twist * v;
                            self.map.transpose_cluster(
                                group * c + 1 + j,
                                t.as_slice().try_into().unwrap(),
                                &mut column,
                            );
                            col.iter_mut().zip(&column).for_each(|(a, x)| *a += x);
                        }
                    }
                }
            }
            rotations.push(rot);
        }
        Ok(Linearization {
            value,
            gradient,
            factor,
            rotations,
            gradients,
        })
    }

    /// ‖D⁻¹ g‖.
    pub fn residual(&self, gradient: &[f64]) -> f64 {
        gradient
            .iter()
            .zip(self.d)
            .map(|(g, d)| (g / d) * (g / d))
            .sum::<f64>()
            .sqrt()
    }

    /// H = D − U Uᵀ at `lin` (which must carry its factor), factored.
    pub fn system(&self, lin: &Linearization) -> Result<SpdSolver> {
        let k = lin.gradient.len();
        let r3 = lin.factor.len() / k.max(1);
        let mut hess = Mat::<f64>::zeros(k, k);
        for i in 0..k {
            hess[(i, i)] = self.d[i];
        }
        faer::linalg::matmul::triangular::matmul(
            hess.as_mut(),
            faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
            Accum::Add,
            faer::MatRef::from_column_major_slice(&lin.factor, k, r3),
            faer::linalg::matmul::triangular::BlockStructure::Rectangular,
            faer::MatRef::from_column_major_slice(&lin.factor, k, r3).transpose(),
            faer::linalg::matmul::triangular::BlockStructure::Rectangular,
            -1.0,
            Par::Seq,
        );
        SpdSolver::new(hess)
    }

    /// One damped Newton iteration from w (updated in place) at its linearization `lin`, with
    /// the Hessian `system` (its own, or one from an earlier w of the step: any positive
    /// definite H gives a descent direction): dw = −H⁻¹∇Φ, then backtracking until Φ
    /// decreases by the Armijo fraction (or, at roundoff of Φ, the residual does). Returns the
    /// iteration and the linearization (without factor) at the new w, None when it stalled.
    pub fn iterate(
        &self,
        w: &mut [f64],
        lin: &Linearization,
        system: &SpdSolver,
    ) -> Result<(NewtonIteration, Option<Linearization>)> {
        let minus_g: Vec<f64> = lin.gradient.iter().map(|g| -g).collect();
        let dw = system.solve(&minus_g);
        let slope: f64 = lin.gradient.iter().zip(&dw).map(|(g, d)| g * d).sum();
        let phi0 = lin.value;
        let res0 = self.residual(&lin.gradient);
        let mut alpha = 1.0;
        let mut halvings = 0;
        loop {
            let trial: Vec<f64> = w.iter().zip(&dw).map(|(a, b)| a + alpha * b).collect();
            let next = self.linearize(&trial, &lin.rotations, &lin.gradients, false)?;
            let (phi, res) = (next.value, self.residual(&next.gradient));
            let armijo = phi <= phi0 + 1e-4 * alpha * slope;
            let at_roundoff = (phi - phi0).abs() <= 1e-13 * phi0.abs() && res < res0;
            if armijo || at_roundoff || alpha < MIN_STEP {
                if armijo || at_roundoff {
                    w.copy_from_slice(&trial);
                    return Ok((
                        NewtonIteration {
                            residual: res,
                            halvings,
                            stalled: false,
                        },
                        Some(next),
                    ));
                }
                // No decrease along a descent direction: Φ and its gradient are at their
                // roundoff. The caller stops there.
                return Ok((
                    NewtonIteration {
                        residual: res0,
                        halvings,
                        stalled: true,
                    },
                    None,
                ));
            }
            alpha *= 0.5;
            halvings += 1;
        }
    }
}

fn axis(p: usize) -> nalgebra::Vector3<f64> {
    let mut a = nalgebra::Vector3::zeros();
    a[p] = 1.0;
    a
}

/// The smallest line-search step tried.
const MIN_STEP: f64 = 1e-6;

fn not_finite(c: usize) -> Error {
    Error::Solver(format!("cluster {c}: deformation gradient is not finite"))
}

/// Whether local-global, at the geometric rate of its last `WINDOW` iterations, would need more
/// than `remaining` further iterations to bring its residual (`history`, one per iteration)
/// down to `target`: then the step switches to Newton.
pub fn predicts_cap(history: &[f64], target: f64, remaining: usize) -> bool {
    const WINDOW: usize = 4;
    let n = history.len();
    if n <= WINDOW {
        return false;
    }
    let (now, then) = (history[n - 1], history[n - 1 - WINDOW]);
    if !(now > target && then > 0.0) {
        return false;
    }
    let rate = (now / then).powf(1.0 / WINDOW as f64);
    if rate >= 1.0 {
        return true;
    }
    (target / now).ln() / rate.ln() > remaining as f64
}
