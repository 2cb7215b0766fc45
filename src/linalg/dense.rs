//! Small dense k × k kernels of the reduced models (k = a subspace's dimension, at most a few
//! hundred): inverses and generalized eigenproblems on the range of a metric, orthonormal
//! ranges, and single-threaded products for per-step work, where a thread hand-off would cost
//! more than the product.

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
    let (t, sigma) = ritz_pairs(a, metric, rel_tol)?;
    let scale = sigma.iter().fold(0.0f64, |m, s| m.max(s.abs()));
    if !sigma.iter().all(|&s| s > 1e-14 * scale) {
        return None;
    }
    Some((t, sigma))
}

/// The Rayleigh–Ritz pairs of a symmetric pencil (A, M) on the range of M: T (k × k') and σ
/// ascending with TᵀMT = I and TᵀAT = Σ, as [`modal_coordinates`] but A may be singular or
/// indefinite (a Laplacian's constant). None if M vanishes or something is not finite.
pub fn ritz_pairs(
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
    if !sigma.iter().all(|s| s.is_finite()) {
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

/// The Cholesky factor of `hess` (lower triangle) by faer on one thread, for the small systems
/// factored once per iteration; None when it is not numerically positive definite. faer's
/// `Mat::llt` runs on the global (rayon) parallelism, whose hand-offs cost several times the
/// factorization itself at k ≈ 150 (measured 274 µs against ~90 µs per mixed-step solve).
fn cholesky_seq(hess: &faer::Mat<f64>) -> Option<faer::Mat<f64>> {
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::linalg::cholesky::llt;
    let par = faer::Par::Seq;
    let mut l = hess.clone();
    let req = llt::factor::cholesky_in_place_scratch::<f64>(l.nrows(), par, Default::default());
    let mut buf = MemBuffer::new(req);
    llt::factor::cholesky_in_place(
        l.as_mut(),
        Default::default(),
        par,
        MemStack::new(&mut buf),
        Default::default(),
    )
    .ok()?;
    Some(l)
}

/// A factored dense SPD system, for solving it with several right-hand sides (see
/// [`solve_spd`] for the scaling and the fallback).
pub struct SpdSolver {
    scale: Vec<f64>,
    factor: SpdFactor,
}

enum SpdFactor {
    /// L of the scaled matrix.
    Cholesky(faer::Mat<f64>),
    /// Eigenvectors and the clamped eigenvalues' inverses.
    Eigen { u: faer::Mat<f64>, inv_s: Vec<f64> },
}

impl SpdSolver {
    /// Factors `hess` (lower triangle given).
    pub fn new(mut hess: faer::Mat<f64>) -> crate::error::Result<Self> {
        let k = hess.nrows();
        let scale: Vec<f64> = (0..k)
            .map(|i| {
                let d = hess[(i, i)];
                if d > 0.0 && d.is_finite() {
                    1.0 / d.sqrt()
                } else {
                    1.0
                }
            })
            .collect();
        for j in 0..k {
            for i in j..k {
                hess[(i, j)] *= scale[i] * scale[j];
            }
        }
        if let Some(l) = cholesky_seq(&hess) {
            return Ok(SpdSolver {
                scale,
                factor: SpdFactor::Cholesky(l),
            });
        }
        for j in 0..k {
            for i in 0..j {
                hess[(i, j)] = hess[(j, i)];
            }
        }
        let eig = hess.self_adjoint_eigen(faer::Side::Lower).map_err(|_| {
            crate::error::Error::Solver("a dense SPD system has no eigendecomposition".into())
        })?;
        let (u, s) = (eig.U(), eig.S());
        let top = (0..k).map(|i| s[i]).fold(0.0f64, f64::max);
        if !(top > 0.0 && top.is_finite()) {
            return Err(crate::error::Error::Solver(
                "a dense SPD system is not positive definite".into(),
            ));
        }
        let floor = 1e-14 * top;
        Ok(SpdSolver {
            scale,
            factor: SpdFactor::Eigen {
                u: u.to_owned(),
                inv_s: (0..k).map(|i| 1.0 / s[i].max(floor)).collect(),
            },
        })
    }

    /// H⁻¹ b.
    pub fn solve(&self, b: &[f64]) -> Vec<f64> {
        let k = b.len();
        let mut rhs = faer::Col::<f64>::from_fn(k, |i| b[i] * self.scale[i]);
        let y = match &self.factor {
            SpdFactor::Cholesky(l) => {
                faer::linalg::cholesky::llt::solve::solve_in_place(
                    l.as_ref(),
                    rhs.as_mat_mut(),
                    faer::Par::Seq,
                    faer::dyn_stack::MemStack::new(&mut []),
                );
                rhs
            }
            SpdFactor::Eigen { u, inv_s } => {
                let ut_b = u.transpose() * &rhs;
                let w = faer::Col::<f64>::from_fn(k, |i| ut_b[i] * inv_s[i]);
                u * w
            }
        };
        (0..k).map(|i| y[i] * self.scale[i]).collect()
    }
}

/// x = H⁻¹b for a dense SPD system (lower triangle given; the mixed step's and the latent
/// Gauss–Newton's). H is scaled symmetrically to a unit diagonal first: with a stiffness
/// contrast of 1e12 its diagonal spans as many orders of magnitude, and Cholesky on the
/// unscaled matrix loses the soft directions to roundoff and can meet a non-positive pivot; on
/// the scaled one its error is relative to each entry's own scale (van der Sluis). A matrix still not numerically positive definite is solved through
/// its symmetric eigendecomposition with the eigenvalues clamped at 1e-14 of the largest.
pub fn solve_spd(hess: faer::Mat<f64>, b: &[f64]) -> crate::error::Result<Vec<f64>> {
    Ok(SpdSolver::new(hess)?.solve(b))
}
