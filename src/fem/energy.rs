//! Hyperelastic energy densities Ψ(F) with first Piola–Kirchhoff stress P = ∂Ψ/∂F and the
//! Hessian ∂²Ψ/∂F², optionally projected to positive semi-definite.
//!
//! The rotation-invariant energies (ARAP, corotational, stable Neo-Hookean) are written in the
//! signed singular values σ of F and their Hessians are assembled from the analytic eigensystem
//! of isotropic energies (Smith, de Goes, Kim 2019): three scaling modes from the 3×3 Hessian in
//! σ, and for each pair (i, j) a twist mode with eigenvalue (Ψᵢ + Ψⱼ)/(σᵢ + σⱼ) and a flip mode
//! with (Ψᵢ − Ψⱼ)/(σᵢ − σⱼ). PSD projection clamps those nine eigenvalues at zero — exact and
//! cheap, no 9×9 eigensolve. Flip eigenvalues are written in closed form without the division.
//!
//! Conventions (so that every model linearizes to the same linear elasticity at rest):
//! - linear: Ψ = μ‖ε‖² + λ/2 tr²ε, ε = sym(F) − I
//! - ARAP: Ψ = μ‖F − R‖² (R the polar rotation)
//! - corotational: Ψ = μ‖F − R‖² + λ/2 tr²(S − I), S = Rᵀ F
//! - stable Neo-Hookean (Smith et al. 2018): Ψ = μ/2 (I_C − 3) − μ(J − 1) + λ'/2 (J − 1)²
//!   with λ' = λ + μ, which linearizes to Lamé (μ, λ).

use super::Lame;
use crate::linalg::small::signed_svd;
use nalgebra::{Matrix3, SMatrix, Vector3};
use serde::{Deserialize, Serialize};

pub type Hessian9 = SMatrix<f64, 9, 9>;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Hash)]
#[serde(rename_all = "kebab-case")]
pub enum EnergyModel {
    Linear,
    Arap,
    Corotational,
    StableNeoHookean,
}

impl std::str::FromStr for EnergyModel {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "linear" => Ok(EnergyModel::Linear),
            "arap" => Ok(EnergyModel::Arap),
            "corotational" => Ok(EnergyModel::Corotational),
            "stable-neo-hookean" | "snh" => Ok(EnergyModel::StableNeoHookean),
            _ => Err(format!(
                "unknown material model `{s}` (linear | arap | corotational | stable-neo-hookean)"
            )),
        }
    }
}

/// Isotropic energy expressed in signed singular values: value, gradient, Hessian, and the
/// twist/flip eigenvalues for the pairs (0,1), (0,2), (1,2).
struct SigmaTerms {
    psi: f64,
    grad: Vector3<f64>,
    hess: Matrix3<f64>,
    twist: [f64; 3],
    flip: [f64; 3],
}

const PAIRS: [(usize, usize, usize); 3] = [(0, 1, 2), (0, 2, 1), (1, 2, 0)];

/// (Ψᵢ + Ψⱼ)/(σᵢ + σⱼ) for energies whose Ψᵢ = 2μ(σᵢ − 1) + c: the denominator vanishes only
/// for elements collapsed to a line, where we keep its sign and bound it away from zero.
fn guarded_ratio(num: f64, den: f64) -> f64 {
    const TINY: f64 = 1e-12;
    let den = if den.abs() < TINY {
        TINY.copysign(if den == 0.0 { 1.0 } else { den })
    } else {
        den
    };
    num / den
}

fn corotational_terms(s: &Vector3<f64>, mu: f64, lambda: f64) -> SigmaTerms {
    let tr = s.sum() - 3.0;
    let psi = mu * s.iter().map(|x| (x - 1.0).powi(2)).sum::<f64>() + 0.5 * lambda * tr * tr;
    let grad = s.map(|x| 2.0 * mu * (x - 1.0) + lambda * tr);
    let hess = Matrix3::identity() * (2.0 * mu) + Matrix3::repeat(lambda);
    let mut twist = [0.0; 3];
    let mut flip = [0.0; 3];
    for (p, &(i, j, _)) in PAIRS.iter().enumerate() {
        twist[p] = guarded_ratio(grad[i] + grad[j], s[i] + s[j]);
        flip[p] = 2.0 * mu;
    }
    SigmaTerms {
        psi,
        grad,
        hess,
        twist,
        flip,
    }
}

fn neo_hookean_terms(s: &Vector3<f64>, mu: f64, lambda: f64) -> SigmaTerms {
    let lam = lambda + mu;
    let j = s[0] * s[1] * s[2];
    let ic = s.norm_squared();
    let psi = 0.5 * mu * (ic - 3.0) - mu * (j - 1.0) + 0.5 * lam * (j - 1.0).powi(2);
    let others = |i: usize| match i {
        0 => s[1] * s[2],
        1 => s[0] * s[2],
        _ => s[0] * s[1],
    };
    let c = lam * (j - 1.0) - mu;
    let grad = Vector3::new(
        mu * s[0] + c * others(0),
        mu * s[1] + c * others(1),
        mu * s[2] + c * others(2),
    );
    let mut hess = Matrix3::zeros();
    for i in 0..3 {
        hess[(i, i)] = mu + lam * others(i).powi(2);
    }
    for &(i, k, m) in &PAIRS {
        let v = s[m] * (lam * (2.0 * j - 1.0) - mu);
        hess[(i, k)] = v;
        hess[(k, i)] = v;
    }
    let mut twist = [0.0; 3];
    let mut flip = [0.0; 3];
    for (p, &(_, _, k)) in PAIRS.iter().enumerate() {
        twist[p] = mu + c * s[k];
        flip[p] = mu - c * s[k];
    }
    SigmaTerms {
        psi,
        grad,
        hess,
        twist,
        flip,
    }
}

/// The outcome of evaluating Ψ at one F: None when F is not finite (reported by the caller).
impl EnergyModel {
    fn sigma_terms(&self, s: &Vector3<f64>, l: Lame) -> SigmaTerms {
        match self {
            EnergyModel::Arap => corotational_terms(s, l.mu, 0.0),
            EnergyModel::Corotational => corotational_terms(s, l.mu, l.lambda),
            EnergyModel::StableNeoHookean => neo_hookean_terms(s, l.mu, l.lambda),
            EnergyModel::Linear => unreachable!("linear energy is not written in singular values"),
        }
    }

    /// Energy density only (cheaper than with the stress; used by line searches).
    pub fn density(&self, f: &Matrix3<f64>, l: Lame) -> Option<f64> {
        match self {
            EnergyModel::Linear => {
                if !f.iter().all(|x| x.is_finite()) {
                    return None;
                }
                let eps = (f + f.transpose()) * 0.5 - Matrix3::identity();
                Some(l.mu * eps.norm_squared() + 0.5 * l.lambda * eps.trace().powi(2))
            }
            _ => {
                let svd = signed_svd(f)?;
                Some(self.sigma_terms(&svd.sigma, l).psi)
            }
        }
    }

    /// Ψ(F) and P(F).
    pub fn density_and_stress(&self, f: &Matrix3<f64>, l: Lame) -> Option<(f64, Matrix3<f64>)> {
        match self {
            EnergyModel::Linear => {
                let psi = self.density(f, l)?;
                let eps = (f + f.transpose()) * 0.5 - Matrix3::identity();
                Some((
                    psi,
                    eps * (2.0 * l.mu) + Matrix3::identity() * (l.lambda * eps.trace()),
                ))
            }
            _ => {
                let svd = signed_svd(f)?;
                let st = self.sigma_terms(&svd.sigma, l);
                Some((
                    st.psi,
                    svd.u * Matrix3::from_diagonal(&st.grad) * svd.v.transpose(),
                ))
            }
        }
    }

    /// ∂²Ψ/∂F² in column-major vec(F) coordinates (index i + 3j for F_ij), PSD-projected when
    /// `project` is set.
    pub fn hessian(&self, f: &Matrix3<f64>, l: Lame, project: bool) -> Option<Hessian9> {
        match self {
            EnergyModel::Linear => {
                if !f.iter().all(|x| x.is_finite()) {
                    return None;
                }
                // Constant and PSD for μ > 0 and bulk modulus λ + 2μ/3 > 0 (ν ∈ (−1, ½)).
                let mut h = Hessian9::zeros();
                for i in 0..3 {
                    for j in 0..3 {
                        h[(i + 3 * j, i + 3 * j)] += l.mu;
                        h[(i + 3 * j, j + 3 * i)] += l.mu;
                    }
                }
                for i in 0..3 {
                    for k in 0..3 {
                        h[(4 * i, 4 * k)] += l.lambda;
                    }
                }
                Some(h)
            }
            _ => {
                let svd = signed_svd(f)?;
                let st = self.sigma_terms(&svd.sigma, l);
                let (u, v) = (svd.u, svd.v);
                let mut h = Hessian9::zeros();
                let mut add_mode = |lambda: f64, d: Matrix3<f64>| {
                    let lambda = if project { lambda.max(0.0) } else { lambda };
                    if lambda == 0.0 {
                        return;
                    }
                    let q = u * d * v.transpose();
                    let qv = SMatrix::<f64, 9, 1>::from_column_slice(q.as_slice());
                    h += qv * qv.transpose() * lambda;
                };
                let eig = st.hess.symmetric_eigen();
                for k in 0..3 {
                    add_mode(
                        eig.eigenvalues[k],
                        Matrix3::from_diagonal(&eig.eigenvectors.column(k).into_owned()),
                    );
                }
                let r = std::f64::consts::FRAC_1_SQRT_2;
                for (p, &(i, j, _)) in PAIRS.iter().enumerate() {
                    let mut tw = Matrix3::zeros();
                    tw[(i, j)] = r;
                    tw[(j, i)] = -r;
                    add_mode(st.twist[p], tw);
                    let mut fl = Matrix3::zeros();
                    fl[(i, j)] = r;
                    fl[(j, i)] = r;
                    add_mode(st.flip[p], fl);
                }
                Some(h)
            }
        }
    }
}
