//! The symmetric stretch of mixed FEM: S(F) of the polar decomposition F = R S as six numbers
//! s = (S₀₀, S₁₁, S₂₂, S₀₁, S₀₂, S₁₂), its derivative ∂s/∂F, and an isotropic energy Ψ
//! written on s (value, gradient, PSD Hessian in those six numbers).
//!
//! R comes from the polar decomposition warm-started at the previous rotation (a Newton step or
//! two, [`polar_rotation_near`]), S = sym(RᵀF). The derivative follows from Rᵀ dF = Ω S + dS
//! with Ω = [ω]× skew: the skew part gives [ω]×S + S[ω]× = [(tr S·I − S) ω]× = A − Aᵀ for
//! A = Rᵀ dF, so ω = (tr S·I − S)⁻¹ axial(A − Aᵀ) and dS = A − Ω S. tr S·I − S has the
//! eigenvalues σᵢ + σⱼ: for an inverted tet (S indefinite) they can vanish, and there the signed
//! SVD's form is used, with the denominators bounded away from zero as the energies' twist terms
//! are (F = U Σ Vᵀ, Â = Uᵀ dF V, dŜᵢᵢ = Âᵢᵢ, dŜᵢⱼ = (σᵢ Âᵢⱼ + σⱼ Âⱼᵢ)/(σᵢ + σⱼ), dS = V dŜ Vᵀ).

use crate::fem::{EnergyModel, Lame};
use crate::linalg::small::{polar_rotation, polar_rotation_near, signed_svd};
use nalgebra::{Matrix3, SMatrix, SVector};

pub type Vec6 = SVector<f64, 6>;
pub type Mat6 = SMatrix<f64, 6, 6>;
/// ∂s/∂vec(F), vec column-major (index i + 3j for Fᵢⱼ).
pub type Jacobian69 = SMatrix<f64, 6, 9>;

/// Index pairs of s's six entries.
const ENTRIES: [(usize, usize); 6] = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)];

/// The six numbers of a symmetric matrix.
pub fn to_six(s: &Matrix3<f64>) -> Vec6 {
    Vec6::from_fn(|e, _| s[ENTRIES[e]])
}

/// The symmetric matrix of six numbers.
pub fn from_six(s: &Vec6) -> Matrix3<f64> {
    let mut m = Matrix3::zeros();
    for (e, &(i, j)) in ENTRIES.iter().enumerate() {
        m[(i, j)] = s[e];
        m[(j, i)] = s[e];
    }
    m
}

/// S(F) alone; None for non-finite F.
pub fn stretch_of(f: &Matrix3<f64>) -> Option<Vec6> {
    stretch_near(f, &polar_rotation(f)?)
}

/// S(F) with the polar rotation found from the nearby rotation `guess`; None for non-finite F.
pub fn stretch_near(f: &Matrix3<f64>, guess: &Matrix3<f64>) -> Option<Vec6> {
    let r = polar_rotation_near(f, guess)?;
    Some(to_six(&symmetric_part(&(r.transpose() * f))))
}

/// S(F) and ∂s/∂vec(F); None for non-finite F.
pub fn stretch_and_jacobian(f: &Matrix3<f64>) -> Option<(Vec6, Jacobian69)> {
    let mut r = polar_rotation(f)?;
    stretch_and_jacobian_near(f, &mut r)
}

/// S(F) and ∂s/∂vec(F), the polar rotation found from `rotation` (a nearby rotation, replaced
/// by F's); None for non-finite F.
pub fn stretch_and_jacobian_near(
    f: &Matrix3<f64>,
    rotation: &mut Matrix3<f64>,
) -> Option<(Vec6, Jacobian69)> {
    let r = polar_rotation_near(f, rotation)?;
    *rotation = r;
    let s = symmetric_part(&(r.transpose() * f));
    let Some(inv) = (Matrix3::identity() * s.trace() - s)
        .try_inverse()
        .filter(|inv| inv.norm() * s.norm() < 1e8)
    else {
        return svd_stretch_and_jacobian(f);
    };
    // Column i + 3j (dF = eᵢeⱼᵀ): A = Rᵀ eᵢ eⱼᵀ = a eⱼᵀ with a = R's row i, axial(A − Aᵀ) =
    // eⱼ × a, and dS = sym(A) − sym([ω]× S). Written out on arrays: nalgebra's 3 × 3 products
    // per column were 3/4 of a mixed point's work.
    let sm: [[f64; 3]; 3] = std::array::from_fn(|k| std::array::from_fn(|l| s[(k, l)]));
    let mut jac = Jacobian69::zeros();
    for j in 0..3 {
        for i in 0..3 {
            let a = [r[(i, 0)], r[(i, 1)], r[(i, 2)]];
            let w = match j {
                0 => [0.0, -a[2], a[1]],
                1 => [a[2], 0.0, -a[0]],
                _ => [-a[1], a[0], 0.0],
            };
            let omega: [f64; 3] = std::array::from_fn(|k| {
                inv[(k, 0)] * w[0] + inv[(k, 1)] * w[1] + inv[(k, 2)] * w[2]
            });
            // T = [ω]× S, T_kl = ω_{k+1} S_{k+2,l} − ω_{k+2} S_{k+1,l}.
            let t = |k: usize, l: usize| {
                let (k1, k2) = ((k + 1) % 3, (k + 2) % 3);
                omega[k1] * sm[k2][l] - omega[k2] * sm[k1][l]
            };
            let sym_a = |k: usize, l: usize| {
                0.5 * (if l == j { a[k] } else { 0.0 } + if k == j { a[l] } else { 0.0 })
            };
            let col = i + 3 * j;
            for (e, &(k, l)) in ENTRIES.iter().enumerate() {
                jac[(e, col)] = sym_a(k, l) - 0.5 * (t(k, l) + t(l, k));
            }
        }
    }
    Some((to_six(&s), jac))
}

fn symmetric_part(m: &Matrix3<f64>) -> Matrix3<f64> {
    (m + m.transpose()) * 0.5
}

/// The signed SVD's S and ∂s/∂F, for inverted and flattened tets.
fn svd_stretch_and_jacobian(f: &Matrix3<f64>) -> Option<(Vec6, Jacobian69)> {
    const TINY: f64 = 1e-12;
    let svd = signed_svd(f)?;
    let (u, sig, v) = (svd.u, svd.sigma, svd.v);
    let s = to_six(&(v * Matrix3::from_diagonal(&sig) * v.transpose()));
    let mut jac = Jacobian69::zeros();
    for col in 0..9 {
        let mut df = Matrix3::zeros();
        df[(col % 3, col / 3)] = 1.0;
        let a = u.transpose() * df * v;
        let mut ds_hat = Matrix3::zeros();
        for i in 0..3 {
            ds_hat[(i, i)] = a[(i, i)];
            for j in i + 1..3 {
                let mut den = sig[i] + sig[j];
                if den.abs() < TINY {
                    den = TINY.copysign(if den == 0.0 { 1.0 } else { den });
                }
                let d = (sig[i] * a[(i, j)] + sig[j] * a[(j, i)]) / den;
                ds_hat[(i, j)] = d;
                ds_hat[(j, i)] = d;
            }
        }
        let ds = v * ds_hat * v.transpose();
        jac.set_column(col, &to_six(&ds));
    }
    Some((s, jac))
}

/// Ψ at the symmetric stretch s, its gradient in the six numbers (an off-diagonal entry stands
/// for two matrix entries) and its PSD-projected Hessian; None where the energy is undefined.
pub fn energy_on_stretch(model: EnergyModel, l: Lame, s: &Vec6) -> Option<(f64, Vec6, Mat6)> {
    if matches!(model, EnergyModel::Arap | EnergyModel::Corotational) {
        return quadratic_on_stretch(model, l, s);
    }
    let m = from_six(s);
    let (psi, p) = model.density_and_stress(&m, l)?;
    let h9 = model.hessian(&m, l, true)?;
    // vec(S) = E s: column e of E has ones at the (i, j) and (j, i) entries.
    let mut e = SMatrix::<f64, 9, 6>::zeros();
    for (k, &(i, j)) in ENTRIES.iter().enumerate() {
        e[(i + 3 * j, k)] = 1.0;
        e[(j + 3 * i, k)] = 1.0;
    }
    let pv = SVector::<f64, 9>::from_column_slice(p.as_slice());
    Some((psi, e.transpose() * pv, e.transpose() * h9 * e))
}

/// ARAP and corotational are quadratic in S: Ψ = μ‖S − I‖² + ½λ(tr S − 3)² (λ = 0 for ARAP),
/// the same as their Σ(σᵢ − 1)² forms since S's eigenvalues are F's signed singular values.
/// Written out, no SVD: this is most of a mixed step's per-point work otherwise.
fn quadratic_on_stretch(model: EnergyModel, l: Lame, s: &Vec6) -> Option<(f64, Vec6, Mat6)> {
    if !s.iter().all(|x| x.is_finite()) {
        return None;
    }
    let lambda = if model == EnergyModel::Arap {
        0.0
    } else {
        l.lambda
    };
    let tr = s[0] + s[1] + s[2] - 3.0;
    let diag = (0..3).map(|i| (s[i] - 1.0).powi(2)).sum::<f64>();
    let off = (3..6).map(|i| s[i] * s[i]).sum::<f64>();
    let psi = l.mu * (diag + 2.0 * off) + 0.5 * lambda * tr * tr;
    let mut g = Vec6::zeros();
    let mut h = Mat6::zeros();
    for i in 0..3 {
        g[i] = 2.0 * l.mu * (s[i] - 1.0) + lambda * tr;
        g[i + 3] = 4.0 * l.mu * s[i + 3];
        h[(i + 3, i + 3)] = 4.0 * l.mu;
        for j in 0..3 {
            h[(i, j)] = lambda + if i == j { 2.0 * l.mu } else { 0.0 };
        }
    }
    Some((psi, g, h))
}

/// Ψ(s) alone ([`energy_on_stretch`]'s first value, without the derivatives).
pub fn psi_on_stretch(model: EnergyModel, l: Lame, s: &Vec6) -> Option<f64> {
    match model {
        EnergyModel::Arap | EnergyModel::Corotational => {
            quadratic_on_stretch(model, l, s).map(|e| e.0)
        }
        _ => model.density(&from_six(s), l),
    }
}
