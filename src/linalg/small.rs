//! 3×3 kernels: the rotation-variant ("signed") SVD and the polar decomposition built on it.
//! Both are guarded: non-finite input is reported, and reflections are folded into the smallest
//! singular value so U and V are always proper rotations (needed for inverted tets).

use nalgebra::{Matrix3, Vector3};

/// F = U diag(σ) Vᵀ with det U = det V = +1; σ₃ (the smallest in magnitude) may be negative.
#[derive(Debug, Clone, Copy)]
pub struct SignedSvd {
    pub u: Matrix3<f64>,
    pub sigma: Vector3<f64>,
    pub v: Matrix3<f64>,
}

/// Signed SVD of a 3×3 matrix. Returns None for non-finite input or if nalgebra's iteration
/// fails, so callers can report the element instead of propagating NaN.
pub fn signed_svd(f: &Matrix3<f64>) -> Option<SignedSvd> {
    if !f.iter().all(|x| x.is_finite()) {
        return None;
    }
    let svd = nalgebra::SVD::try_new(*f, true, true, f64::EPSILON, 200)?;
    let mut u = svd.u?;
    let mut v = svd.v_t?.transpose();
    let mut sigma = svd.singular_values;
    // Smallest singular value carries the reflection.
    let k = (0..3)
        .min_by(|&a, &b| sigma[a].total_cmp(&sigma[b]))
        .unwrap_or(2);
    if u.determinant() < 0.0 {
        u.column_mut(k).neg_mut();
        sigma[k] = -sigma[k];
    }
    if v.determinant() < 0.0 {
        v.column_mut(k).neg_mut();
        sigma[k] = -sigma[k];
    }
    Some(SignedSvd { u, sigma, v })
}

/// The rotation R of the polar decomposition F = R S (R = U Vᵀ of the signed SVD). For a
/// degenerate F the rotation is still a proper rotation (any one that is closest).
pub fn polar_rotation(f: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    signed_svd(f).map(|s| s.u * s.v.transpose())
}
