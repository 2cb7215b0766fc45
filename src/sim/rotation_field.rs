//! A rotation that varies linearly over a cluster: the local step of
//! [`ClusterRotations::Linear`](super::ClusterRotations).
//!
//! One rotation per cluster charges a bending cluster for the spread of its tets' rotations as
//! if it were strain: on a rigged quadruped's thin legs, in-sample POD (16 vectors, 140 clusters)
//! follows the full space to 0.59 where its exact per-tet integration gives 0.054. Here each tet
//! t of cluster c is fitted with R_c (I + [Θ_c ΔX_t]×), ΔX_t the tet's rest offset from the
//! cluster's centroid: the first-order rotation field of a cluster that bends. The cluster's
//! energy is
//!
//!   E_c = min_{R, Θ} Σ_{t∈c} V_t μ_t ‖F_t − R (I + [Θ ΔX_t]×)‖²,
//!
//! and everything it needs of the tets is the weighted mean F̄_c and the first moments
//! F¹_cj = Σ ŵ_t ΔX̂_tj F_t (ΔX̂ = ΔX/ℓ_c, [`crate::cubature::MomentAverage`]), linear maps of the
//! reduced coordinates precomputed like F̄_c: a step still never touches the mesh. With θ_j the
//! columns of ℓ_c Θ_c and Ĉ the normalized second moment,
//!
//!   E_c / W_c = const − 2⟨F̄ + Σ_j F¹_j [θ_j]×ᵀ, R⟩ + 2 Σ_jl Ĉ_jl θ_j·θ_l,
//!
//! so for fixed Θ the best R is polar(F̄ + Σ_j F¹_j [θ_j]×ᵀ), and for fixed R the best Θ solves
//! Θ Ĉ = Ω, ω_j = axial(skew(Rᵀ F¹_j)). The local step alternates the two from the last
//! iterate's Θ (each half decreases E_c, so local-global stays a descent), and the global step
//! reads y_0 = 2W vec(R − I) through the mean's map and y_j = 2W vec(R [θ_j]×) through the
//! moments'. The global matrix does not change: the quadratic Σ V μ ‖F‖² is exact as before.
//!
//! The target R(I + [a]×) is a rotation to first order in a (the rotation's spread across the
//! cluster); its stretch, ½|a|², goes uncharged, as the rotation spread did not before.

use crate::linalg::small::polar_rotation_near;
use nalgebra::{Matrix3, Vector3};

/// How the clustered ARAP energy of the reduced integrator rotates a cluster's tets.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClusterRotations {
    /// One rotation per cluster (Fast Complementary Dynamics): the cheapest local step.
    #[default]
    Constant,
    /// A rotation varying linearly over each cluster (this module): ~4× the local step's map
    /// work, for clusters that bend.
    Linear,
}

/// Rows per cluster in the gradient maps: the mean and three first moments.
pub const ROWS: usize = 4;

/// A cluster's moments as the maps give them: 9 values (column-major 3×3) per row, the first
/// row F̄ − I, then F¹_1, F¹_2, F¹_3.
pub type Moments = [f64; 9 * ROWS];

/// The fit of one cluster: its rotation and rotation gradient (columns θ_j), both warm starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClusterFit {
    pub rotation: Matrix3<f64>,
    pub gradient: Matrix3<f64>,
}

impl ClusterFit {
    pub const REST: ClusterFit = ClusterFit {
        rotation: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        gradient: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };
}

fn mat(g: &[f64]) -> Matrix3<f64> {
    Matrix3::from_column_slice(g)
}

/// axial(skew(A)): the ω with ⟨A, [θ]×⟩ = 2 ω·θ.
fn axial(a: &Matrix3<f64>) -> Vector3<f64> {
    0.5 * Vector3::new(
        a[(2, 1)] - a[(1, 2)],
        a[(0, 2)] - a[(2, 0)],
        a[(1, 0)] - a[(0, 1)],
    )
}

/// F̄ + Σ_j F¹_j [θ_j]×ᵀ: the matrix whose polar factor is the best R for a given Θ.
fn target_moment(g: &Moments, gradient: &Matrix3<f64>) -> Matrix3<f64> {
    let mut m = mat(&g[..9]) + Matrix3::identity();
    for j in 0..3 {
        let theta: Vector3<f64> = gradient.column(j).into();
        m -= mat(&g[9 * (j + 1)..9 * (j + 2)]) * theta.cross_matrix();
    }
    m
}

/// One local fit from the warm start `fit` (the last iterate's): Θ for its R, then R for that
/// Θ. Each half minimizes E_c over its block with the other held, so the fit never raises
/// E_c above the warm start's. `inverse_moment` is Ĉ⁺ (column-major). None when a moment is
/// not finite (as [`polar_rotation_near`]; the caller names the cluster).
pub fn fit_cluster(g: &Moments, inverse_moment: &[f64; 9], fit: &mut ClusterFit) -> Option<()> {
    let mut omega = Matrix3::zeros();
    for j in 0..3 {
        let moment = mat(&g[9 * (j + 1)..9 * (j + 2)]);
        omega.set_column(j, &axial(&(fit.rotation.transpose() * moment)));
    }
    fit.gradient = omega * mat(inverse_moment);
    fit.rotation = polar_rotation_near(&target_moment(g, &fit.gradient), &fit.rotation)?;
    Some(())
}

/// Alternations that settle a fit to roundoff from the last iterate's (where the energy must
/// be the minimum itself: measuring it, the Newton finish's objective).
pub const SETTLE_PASSES: usize = 6;

/// [`fit_cluster`] repeated [`SETTLE_PASSES`] times.
pub fn settle_cluster(g: &Moments, inverse_moment: &[f64; 9], fit: &mut ClusterFit) -> Option<()> {
    for _ in 0..SETTLE_PASSES {
        fit_cluster(g, inverse_moment, fit)?;
    }
    Some(())
}

/// y = 2W vec(R − I) (column-major, the layout of the gradients): the global step's weighted
/// residual of one rotation, a constant cluster's or the mean row of a linear one.
pub fn weighted_residual(rot: &Matrix3<f64>, weight: f64) -> [f64; 9] {
    let mut y: [f64; 9] = rot.as_slice().try_into().unwrap();
    y[0] -= 1.0;
    y[4] -= 1.0;
    y[8] -= 1.0;
    y.map(|v| 2.0 * weight * v)
}

/// The global step's weighted residuals of a fitted cluster: y_0 = 2W vec(R − I) for the mean's
/// row, y_j = 2W vec(R [θ_j]×) for the moments'.
pub fn weighted_residuals(fit: &ClusterFit, weight: f64) -> Moments {
    let mut y = [0.0; 9 * ROWS];
    y[..9].copy_from_slice(&weighted_residual(&fit.rotation, weight));
    for j in 0..3 {
        let theta: Vector3<f64> = fit.gradient.column(j).into();
        let rotated = fit.rotation * theta.cross_matrix();
        for (y, r) in y[9 * (j + 1)..9 * (j + 2)]
            .iter_mut()
            .zip(rotated.as_slice())
        {
            *y = 2.0 * weight * r;
        }
    }
    y
}

/// E_c minus its exactly integrated quadratic part, for a fit that is optimal in Θ for its R:
/// 2W (tr F̄ − ⟨M, R⟩ + Σ_jl Ĉ_jl θ_j·θ_l) with M = F̄ + Σ_j F¹_j [θ_j]×ᵀ (the
/// [`super::reduced::ReducedSim::elastic_energy`] split: ½uᵀLu holds Σ V μ ‖F − I‖²).
pub fn rotation_energy(g: &Moments, moment: &[f64; 9], fit: &ClusterFit, weight: f64) -> f64 {
    let f_bar = mat(&g[..9]) + Matrix3::identity();
    let m = target_moment(g, &fit.gradient);
    let spread = (fit.gradient.transpose() * fit.gradient)
        .component_mul(&mat(moment))
        .sum();
    2.0 * weight * (f_bar.trace() - m.dot(&fit.rotation) + spread)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bent cluster: tets along x, each rotated about z by κ x (a circular arc). A constant
    /// rotation charges the spread; the linear field fits it to second order in κ.
    #[test]
    fn fits_a_bending_cluster_to_second_order() {
        let xs: Vec<f64> = (0..9).map(|i| -0.4 + 0.1 * i as f64).collect();
        let w = 1.0 / xs.len() as f64;
        let radius = (xs.iter().map(|x| w * x * x).sum::<f64>()).sqrt();
        for kappa in [0.1f64, 0.2] {
            let rot = |x: f64| nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), kappa * x);
            let mut g = [0.0; 9 * ROWS];
            for &x in &xs {
                let f = *rot(x).matrix();
                for (row, weight) in [(0, w), (1, w * x / radius)] {
                    let target = &mut g[9 * row..9 * row + 9];
                    for (t, v) in target.iter_mut().zip(f.as_slice()) {
                        *t += weight * v;
                    }
                }
            }
            for v in &mut g[..9].iter_mut().step_by(4) {
                *v -= 1.0;
            }
            // Ĉ = e_x e_xᵀ: the cluster is a line along x.
            let moment = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
            let mut fit = ClusterFit::REST;
            for _ in 0..5 {
                fit_cluster(&g, &moment, &mut fit).unwrap();
            }
            // Θ's x column, per unit of x, is the curvature about z.
            let slope = fit.gradient[(2, 0)] / radius;
            assert!(
                (slope - kappa).abs() < 0.01 * kappa,
                "slope {slope} for κ {kappa}"
            );
            // Totals: the exactly integrated Σ ŵ‖F − I‖² plus each model's rotation part. The
            // exact energy of pure rotations is 0; a constant rotation charges the spread.
            let quad: f64 = xs
                .iter()
                .map(|&x| w * (rot(x).matrix() - Matrix3::identity()).norm_squared())
                .sum();
            let f_bar = mat(&g[..9]) + Matrix3::identity();
            let sigma = crate::linalg::small::signed_svd(&f_bar)
                .unwrap()
                .sigma
                .sum();
            let uniform = quad + 2.0 * (f_bar.trace() - sigma);
            let linear = quad + rotation_energy(&g, &moment, &fit, 1.0);
            let spread = 2.0 * xs.iter().map(|x| w * (kappa * x).powi(2)).sum::<f64>();
            assert!(
                (uniform - spread).abs() < 0.05 * spread,
                "uniform {uniform} vs spread {spread}"
            );
            assert!(
                linear.abs() < 0.01 * uniform,
                "linear {linear} vs uniform {uniform}"
            );
        }
    }
}
