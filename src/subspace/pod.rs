//! POD: mass-weighted PCA of snapshot displacements. With M the lumped mass (per DOF), the thin
//! SVD M^{1/2} U = Q Σ Vᵀ gives the M-orthonormal basis B = M^{-1/2} Q_k, which minimizes the
//! M-norm projection error of the snapshots; the captured energy is Σ_{i<k} σᵢ² / Σ σᵢ².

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
    let svd = weighted
        .thin_svd()
        .map_err(|e| Error::Solver(format!("POD SVD failed: {e:?}")))?;
    let sv: Vec<f64> = (0..s.min(n3)).map(|i| svd.S()[i]).collect();
    let total: f64 = sv.iter().map(|x| x * x).sum();
    if total == 0.0 {
        return Err(Error::param("snapshots", "are all zero"));
    }
    let mut acc = 0.0;
    let captured_energy = sv[..k]
        .iter()
        .map(|x| {
            acc += x * x;
            acc / total
        })
        .collect();
    // Directions beyond the snapshots' numerical rank are roundoff, not motion.
    let rank = sv.iter().filter(|&&x| x > 1e-10 * sv[0]).count();
    if k > rank {
        return Err(Error::param(
            "modes",
            format!("POD dimension {k} exceeds the snapshots' numerical rank {rank}"),
        ));
    }
    // B = X V Σ⁻¹ (M-orthonormal): computed from the snapshots themselves, so a DOF that never
    // moves (a pin) has exactly zero rows, which the SVD's U would only give to roundoff.
    let v = svd.V();
    let columns = Mat::<f64>::from_fn(n3, k, |i, j| {
        (0..s).map(|q| snapshots[(i, q)] * v[(q, j)]).sum::<f64>() / sv[j]
    });
    Ok(Pod {
        basis: DenseBasis { columns },
        singular_values: sv,
        captured_energy,
    })
}
