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

/// The rotation R of the polar decomposition F = R S. For det F > 0 it is computed by Higham's
/// scaled Newton iteration X ← ½(ζX + ζ⁻¹X⁻ᵀ) with the Frobenius-norm scaling
/// ζ = (‖X⁻¹‖/‖X‖)^½ (quadratic convergence in a handful of 3×3 cofactor steps: an order of
/// magnitude cheaper than an SVD, which matters in the reduced integrator's inner loop).
/// Inverted or nearly singular F falls back to the signed SVD, which still returns a proper
/// rotation (any one that is closest for a degenerate F).
pub fn polar_rotation(f: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if !f.iter().all(|x| x.is_finite()) {
        return None;
    }
    let scale = f.norm();
    if scale == 0.0 {
        return Some(Matrix3::identity());
    }
    let mut x = f / scale;
    let mut scaled = true;
    for _ in 0..40 {
        let det = x.determinant();
        // Fallback threshold: σ_min/σ_max below ~1e-6 (det of the normalized matrix ≲ 1e-12).
        if det.is_nan() || det <= 1e-12 {
            break;
        }
        let cof = Matrix3::new(
            x[(1, 1)] * x[(2, 2)] - x[(1, 2)] * x[(2, 1)],
            x[(1, 2)] * x[(2, 0)] - x[(1, 0)] * x[(2, 2)],
            x[(1, 0)] * x[(2, 1)] - x[(1, 1)] * x[(2, 0)],
            x[(0, 2)] * x[(2, 1)] - x[(0, 1)] * x[(2, 2)],
            x[(0, 0)] * x[(2, 2)] - x[(0, 2)] * x[(2, 0)],
            x[(0, 1)] * x[(2, 0)] - x[(0, 0)] * x[(2, 1)],
            x[(0, 1)] * x[(1, 2)] - x[(0, 2)] * x[(1, 1)],
            x[(0, 2)] * x[(1, 0)] - x[(0, 0)] * x[(1, 2)],
            x[(0, 0)] * x[(1, 1)] - x[(0, 1)] * x[(1, 0)],
        );
        // X⁻ᵀ = cof(X) / det X.
        let inv_t = cof * (1.0 / det);
        // Scaling speeds up the early steps; near convergence it is 1 to roundoff and is
        // dropped so the last steps are plain Newton.
        let zeta = if scaled {
            (inv_t.norm() / x.norm()).sqrt()
        } else {
            1.0
        };
        let next = (x * zeta + inv_t * (1.0 / zeta)) * 0.5;
        let change = (next - x).norm();
        x = next;
        scaled = change > 1e-3;
        // The error after a step is ≈ ½ change²: below 1e-8 the next iterate is exact to
        // roundoff, so one plain step finishes.
        if change < 1e-8 {
            let inv_t = x.try_inverse()?.transpose();
            return Some((x + inv_t) * 0.5);
        }
    }
    signed_svd(f).map(|s| s.u * s.v.transpose())
}

/// The polar rotation of F, starting from a nearby rotation `guess` (the previous iterate of a
/// local-global solver): Newton's method for max_R tr(RᵀF) on the rotation group. With
/// M = RᵀF, the step is ω = H⁻¹a, a = axial(M − Mᵀ), H = tr(M)I − sym(M), applied through the
/// Cayley map (exactly orthogonal, second-order accurate, so convergence stays quadratic). The
/// error left after a step ω is about ‖H⁻¹‖‖F‖|ω|², so the iteration stops once that estimate
/// is below 1e-12 (rad): once the solver settles one step of ~130 flops suffices. A guess too
/// far away (H not positive definite, or no convergence in 6 steps) falls back to
/// [`polar_rotation`].
pub fn polar_rotation_near(f: &Matrix3<f64>, guess: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if !f.iter().all(|x| x.is_finite()) {
        return None;
    }
    let scale = f.norm();
    if scale == 0.0 {
        return Some(Matrix3::identity());
    }
    let mut r = *guess;
    for _ in 0..6 {
        let m = r.transpose() * f;
        let a = Vector3::new(
            m[(2, 1)] - m[(1, 2)],
            m[(0, 2)] - m[(2, 0)],
            m[(1, 0)] - m[(0, 1)],
        );
        let tr = m.trace();
        let (s01, s02, s12) = (
            0.5 * (m[(0, 1)] + m[(1, 0)]),
            0.5 * (m[(0, 2)] + m[(2, 0)]),
            0.5 * (m[(1, 2)] + m[(2, 1)]),
        );
        let (h00, h11, h22) = (tr - m[(0, 0)], tr - m[(1, 1)], tr - m[(2, 2)]);
        // H = [[h00, −s01, −s02], [−s01, h11, −s12], [−s02, −s12, h22]]: its adjugate (H is
        // symmetric, so six cofactors), determinant and inverse in closed form.
        let adj00 = h11 * h22 - s12 * s12;
        let adj11 = h00 * h22 - s02 * s02;
        let adj22 = h00 * h11 - s01 * s01;
        let adj01 = s01 * h22 + s02 * s12;
        let adj02 = s01 * s12 + s02 * h11;
        let adj12 = h00 * s12 + s01 * s02;
        let det = h00 * adj00 - s01 * adj01 - s02 * adj02;
        // Positive definiteness by leading minors; relative to ‖F‖.
        let tiny = 1e-8 * scale;
        if !(h00 > tiny && adj22 > tiny * tiny && det > tiny * tiny * tiny) {
            break;
        }
        let adj = Matrix3::new(
            adj00, adj01, adj02, adj01, adj11, adj12, adj02, adj12, adj22,
        );
        let omega = adj * a / det;
        // Cayley map of c = ω/2: Q = I + 2/(1 + |c|²) ([c]× + [c]×²), [c]×² = ccᵀ − |c|²I.
        let c = omega * 0.5;
        let c2 = c.norm_squared();
        let k = 2.0 / (1.0 + c2);
        let q = Matrix3::new(
            1.0 + k * (c[0] * c[0] - c2),
            k * (c[0] * c[1] - c[2]),
            k * (c[0] * c[2] + c[1]),
            k * (c[1] * c[0] + c[2]),
            1.0 + k * (c[1] * c[1] - c2),
            k * (c[1] * c[2] - c[0]),
            k * (c[2] * c[0] - c[1]),
            k * (c[2] * c[1] + c[0]),
            1.0 + k * (c[2] * c[2] - c2),
        );
        r *= q;
        // Error left ≈ ‖H⁻¹‖‖F‖|ω|².
        if omega.norm_squared() * adj.norm() * scale < 1e-12 * det {
            return Some(r);
        }
    }
    polar_rotation(f)
}
