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

/// The inverse of a symmetric positive semi-definite A on the range of a metric M (both k × k):
/// with M = V Λ Vᵀ and V_k the eigenvectors whose eigenvalue exceeds `rel_tol` × the largest,
/// A⁺ = V_k (V_kᵀ A V_k)⁻¹ V_kᵀ. For a reduced system A = M/h² + K whose basis has (nearly)
/// dependent columns, M's null directions move no vertex, so dropping them changes nothing
/// physical and keeps the solve well posed. Returns A⁺ and the number of dropped directions.
pub fn range_inverse(
    a: faer::MatRef<'_, f64>,
    metric: faer::MatRef<'_, f64>,
    rel_tol: f64,
) -> Option<(faer::Mat<f64>, usize)> {
    use faer::linalg::solvers::DenseSolveCore;
    let k = a.nrows();
    let (_, vk) = metric_range(metric, rel_tol)?;
    let ay = mul_seq(vk.transpose(), mul_seq(a, vk.as_ref()).as_ref());
    let inv = ay.llt(faer::Side::Lower).ok()?.inverse();
    let full = mul_seq(vk.as_ref(), mul_seq(inv.as_ref(), vk.transpose()).as_ref());
    let sym = faer::Mat::from_fn(k, k, |i, j| 0.5 * (full[(i, j)] + full[(j, i)]));
    Some((sym, k - vk.ncols()))
}

/// The eigenpairs of a symmetric positive semi-definite metric whose eigenvalue exceeds
/// `rel_tol` × the largest (None if it vanishes or is not finite).
fn metric_range(metric: faer::MatRef<'_, f64>, rel_tol: f64) -> Option<(Vec<f64>, faer::Mat<f64>)> {
    let (vals, u) = symmetric_eigen_seq(metric)?;
    let top = vals.iter().copied().fold(0.0f64, f64::max);
    if !(top.is_finite() && top > 0.0) {
        return None;
    }
    let keep: Vec<usize> = (0..vals.len())
        .filter(|&i| vals[i] > rel_tol * top)
        .collect();
    let vk = faer::Mat::<f64>::from_fn(u.nrows(), keep.len(), |i, j| u[(i, keep[j])]);
    Some((keep.iter().map(|&i| vals[i]).collect(), vk))
}

/// Coordinates in which a symmetric pencil is diagonal on the range of a metric M (both k × k):
/// with M = VΛVᵀ, V_k the eigenvectors whose eigenvalue exceeds `rel_tol` × the largest,
/// T₀ = V_kΛ_k^{-1/2} and T₀ᵀAT₀ = QΣQᵀ, the k × k' matrix T = T₀Q has TᵀMT = I and TᵀAT = Σ.
/// In w (z = Tw) a solve with A is a division by σ and the M-norm is Euclidean; T Σ⁻¹ Tᵀ is
/// [`range_inverse`]'s A⁺. Returns T and σ (ascending), or None if M vanishes, something is not
/// finite, or A is not positive definite on M's range.
pub fn modal_coordinates(
    a: faer::MatRef<'_, f64>,
    metric: faer::MatRef<'_, f64>,
    rel_tol: f64,
) -> Option<(faer::Mat<f64>, Vec<f64>)> {
    let (vals, vk) = metric_range(metric, rel_tol)?;
    let t0 = faer::Mat::<f64>::from_fn(vk.nrows(), vk.ncols(), |i, j| vk[(i, j)] / vals[j].sqrt());
    let at = mul_seq(t0.transpose(), mul_seq(a, t0.as_ref()).as_ref());
    let sym = faer::Mat::from_fn(at.nrows(), at.ncols(), |i, j| {
        0.5 * (at[(i, j)] + at[(j, i)])
    });
    let (sigma, q) = symmetric_eigen_seq(sym.as_ref())?;
    let scale = sigma.iter().fold(0.0f64, |m, s| m.max(s.abs()));
    if !sigma.iter().all(|&s| s.is_finite() && s > 1e-14 * scale) {
        return None;
    }
    Some((mul_seq(t0.as_ref(), q.as_ref()), sigma))
}

/// An orthonormal basis of the range of C (columns whose singular value exceeds `rel_tol` × the
/// largest), by a thin SVD. A constraint Cᵀx = 0 with dependent columns (a rig whose bones'
/// weights are dependent on a coarse mesh, or whose leak weight vanishes where a bone acts)
/// is the same constraint as Qᵀx = 0, and Q keeps every Schur complement positive definite.
pub fn orthonormal_range(c: &faer::Mat<f64>, rel_tol: f64) -> Option<faer::Mat<f64>> {
    if c.ncols() == 0 {
        return Some(c.clone());
    }
    let svd = c.thin_svd().ok()?;
    let sv = svd.S();
    let top = (0..sv.dim()).map(|i| sv[i]).fold(0.0f64, f64::max);
    if !(top.is_finite() && top > 0.0) {
        return None;
    }
    let keep: Vec<usize> = (0..sv.dim()).filter(|&i| sv[i] > rel_tol * top).collect();
    let u = svd.U();
    Some(faer::Mat::from_fn(c.nrows(), keep.len(), |i, j| {
        u[(i, keep[j])]
    }))
}

/// y = A x on one thread (see [`mul_seq`]).
pub fn gemv_seq(a: faer::MatRef<'_, f64>, x: &[f64], y: &mut [f64]) {
    faer::linalg::matmul::matmul(
        faer::ColMut::from_slice_mut(y),
        faer::Accum::Replace,
        a,
        faer::ColRef::from_slice(x),
        1.0,
        faer::Par::Seq,
    );
}

/// A B on one thread: small dense products whose result must not depend on the thread count.
pub fn mul_seq(a: faer::MatRef<'_, f64>, b: faer::MatRef<'_, f64>) -> faer::Mat<f64> {
    let mut out = faer::Mat::<f64>::zeros(a.nrows(), b.ncols());
    faer::linalg::matmul::matmul(
        out.as_mut(),
        faer::Accum::Replace,
        a,
        b,
        1.0,
        faer::Par::Seq,
    );
    out
}

/// Eigenvalues (ascending) and eigenvectors of a small symmetric matrix, on one thread.
fn symmetric_eigen_seq(m: faer::MatRef<'_, f64>) -> Option<(Vec<f64>, faer::Mat<f64>)> {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::evd;
    let k = m.nrows();
    let mut s = faer::diag::Diag::<f64>::zeros(k);
    let mut u = faer::Mat::<f64>::zeros(k, k);
    let params = Default::default();
    let mut mem = MemBuffer::try_new(evd::self_adjoint_evd_scratch::<f64>(
        k,
        evd::ComputeEigenvectors::Yes,
        faer::Par::Seq,
        params,
    ))
    .ok()?;
    evd::self_adjoint_evd(
        m,
        s.as_mut(),
        Some(u.as_mut()),
        faer::Par::Seq,
        MemStack::new(&mut mem),
        params,
    )
    .ok()?;
    Some(((0..k).map(|i| s[i]).collect(), u))
}
