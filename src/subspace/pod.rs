//! POD: mass-weighted PCA of snapshot displacements. With M the lumped mass (per DOF), the thin
//! SVD M^{1/2} U = Q Σ Vᵀ gives the M-orthonormal basis B = M^{-1/2} Q_k, which minimizes the
//! M-norm projection error of the snapshots; the captured energy is Σ_{i<k} σᵢ² / Σ σᵢ².
//! V and Σ come from the smaller Gram matrix (the method of snapshots).

use super::DenseBasis;
use crate::error::{Error, Result};
use faer::Mat;

#[derive(Debug, Clone)]
pub struct Pod {
    pub basis: DenseBasis,
    pub singular_values: Vec<f64>,
    /// Fraction of the snapshots' M-weighted energy captured by each leading dimension.
    pub captured_energy: Vec<f64>,
}

/// The smallest singular value, relative to the largest, that the Gram route trusts.
const GRAM_RESOLVED: f64 = 1e-6;

/// `snapshots`: 3n × s displacement fields; `dof_mass`: 3n lumped masses; `k` ≤ s.
pub fn pod(snapshots: &Mat<f64>, dof_mass: &[f64], k: usize) -> Result<Pod> {
    let (n3, s) = (snapshots.nrows(), snapshots.ncols());
    if dof_mass.len() != n3 {
        return Err(Error::param(
            "pod",
            format!("{} masses for {n3} DOFs", dof_mass.len()),
        ));
    }
    if k == 0 || k > s.min(n3) {
        return Err(Error::param(
            "modes",
            format!("POD dimension {k} must lie in 1..={}", s.min(n3)),
        ));
    }
    if snapshots
        .col_iter()
        .any(|c| c.iter().any(|v| !v.is_finite()))
    {
        return Err(Error::param("snapshots", "contain a non-finite value"));
    }
    if let Some(i) = dof_mass.iter().position(|&m| !(m.is_finite() && m > 0.0)) {
        return Err(Error::param(
            "mass",
            format!("DOF {i} has mass {}", dof_mass[i]),
        ));
    }
    let sqrt_m: Vec<f64> = dof_mass.iter().map(|m| m.sqrt()).collect();
    let weighted = Mat::<f64>::from_fn(n3, s, |i, j| sqrt_m[i] * snapshots[(i, j)]);
    let (sv, v) = match by_gram(&weighted, k)? {
        Some(found) => found,
        None => by_svd(&weighted, k)?,
    };
    let total: f64 = sv.iter().map(|x| x * x).sum();
    let mut acc = 0.0;
    let captured_energy = sv[..k]
        .iter()
        .map(|x| {
            acc += x * x;
            acc / total
        })
        .collect();
    // B = X V Σ⁻¹ (M-orthonormal): computed from the snapshots themselves, so a DOF that never
    // moves (a pin) has exactly zero rows, which a left singular vector would only give to
    // roundoff.
    let columns = snapshots * &v * inverse(&sv[..k]).as_diagonal();
    Ok(Pod {
        basis: DenseBasis { columns },
        singular_values: sv,
        captured_energy,
    })
}

/// The singular values (descending) and the `k` leading right singular vectors of W = M^{1/2} X
/// by the method of snapshots: V and σ² are the eigenpairs of the s × s Gram matrix WᵀW (or,
/// with more snapshots than DOFs, U and σ² those of WWᵀ and V = WᵀUΣ⁻¹). One GEMM and a small
/// eigensolve instead of a thin SVD of the tall matrix: 0.24 s against 1.1 s at 4329 × 720 (the
/// quadruped's four training runs). Through the Gram matrix a singular value is resolved only
/// above ~√ε σ₀; None when the k wanted directions are not all above [`GRAM_RESOLVED`] σ₀ (the
/// caller then takes the SVD, which resolves them to ε σ₀).
fn by_gram(w: &Mat<f64>, k: usize) -> Result<Option<(Vec<f64>, Mat<f64>)>> {
    let tall = w.ncols() <= w.nrows();
    let gram = if tall {
        w.transpose() * w
    } else {
        w * w.transpose()
    };
    let eig = gram
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|e| Error::Solver(format!("POD eigensolve failed: {e:?}")))?;
    let m = gram.nrows();
    // Descending; roundoff can leave the smallest eigenvalues slightly negative.
    let sv: Vec<f64> = (0..m).rev().map(|i| eig.S()[i].max(0.0).sqrt()).collect();
    if sv[0] == 0.0 {
        return Err(Error::param("snapshots", "are all zero"));
    }
    if sv[k - 1] <= GRAM_RESOLVED * sv[0] {
        return Ok(None);
    }
    let u = eig.U();
    let leading = Mat::<f64>::from_fn(m, k, |r, j| u[(r, m - 1 - j)]);
    let v = if tall {
        leading
    } else {
        w.transpose() * &leading * inverse(&sv[..k]).as_diagonal()
    };
    Ok(Some((sv, v)))
}

/// [`by_gram`] by a thin SVD of W, for directions the Gram matrix does not resolve; those
/// below the snapshots' numerical rank (1e-10 σ₀) are roundoff, not motion, and refused.
fn by_svd(w: &Mat<f64>, k: usize) -> Result<(Vec<f64>, Mat<f64>)> {
    let svd = w
        .thin_svd()
        .map_err(|e| Error::Solver(format!("POD SVD failed: {e:?}")))?;
    // Nonzero: the Gram route has seen the snapshots are not all zero.
    let sv: Vec<f64> = (0..w.nrows().min(w.ncols())).map(|i| svd.S()[i]).collect();
    let rank = sv.iter().filter(|&&x| x > 1e-10 * sv[0]).count();
    if k > rank {
        return Err(Error::param(
            "modes",
            format!("POD dimension {k} exceeds the snapshots' numerical rank {rank}"),
        ));
    }
    let v = svd.V();
    Ok((sv, Mat::<f64>::from_fn(w.ncols(), k, |r, j| v[(r, j)])))
}

/// 1/σ per entry, as the column scaling Σ⁻¹.
fn inverse(sv: &[f64]) -> faer::Col<f64> {
    faer::Col::from_fn(sv.len(), |j| 1.0 / sv[j])
}
