//! Rigs: per-vertex linear-blend-skinning weights ω (n × b) over b bones driven by keyframed
//! per-bone affine transforms T_k(t). The rig displacement is
//!
//!   u^r_i = Σ_k ω_ik (T_k − [I | 0]) [X_i; 1] = J p,
//!
//! where J is the LBS lift of ω — exactly the structure of a skinning subspace, so J *is* a
//! [`SkinningBasis`] and p its coordinates (12 per bone, in the skinning layout). Integrators
//! then reuse the skinning machinery (projections, gradient maps) for the rig terms.

pub mod animation;
pub mod diffusion;
pub mod fast_cody;
pub mod playback;

pub use animation::{Animation, Track};

use crate::error::{Error, Result};
use crate::mesh::TetMesh;
use crate::subspace::{SkinningBasis, Subspace};
use faer::Mat;

/// A 3 × 4 affine map x ↦ A x + t stored as rows [A | t].
pub type Affine = [[f64; 4]; 3];

/// The identity map.
pub const IDENTITY: Affine = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
];

/// A skinned rig on a tet mesh: weights on its vertices and an animation of its bones.
#[derive(Debug, Clone)]
pub struct Rig {
    /// n × b LBS weights.
    pub weights: Mat<f64>,
    pub animation: Animation,
}

impl Rig {
    /// Checks that the weights match the mesh and the animation's bones and are finite.
    pub fn new(mesh: &TetMesh, weights: Mat<f64>, animation: Animation) -> Result<Self> {
        let n = mesh.num_vertices();
        if weights.nrows() != n {
            return Err(Error::param(
                "rig weights",
                format!(
                    "{} rows of weights for a mesh of {n} vertices",
                    weights.nrows()
                ),
            ));
        }
        if weights.ncols() == 0 {
            return Err(Error::param("rig", "the rig has no bones"));
        }
        if weights.ncols() != animation.num_bones() {
            return Err(Error::param(
                "rig animation",
                format!(
                    "the animation moves {} bones, the weights have {}",
                    animation.num_bones(),
                    weights.ncols()
                ),
            ));
        }
        for i in 0..n {
            for k in 0..weights.ncols() {
                if !weights[(i, k)].is_finite() {
                    return Err(Error::param(
                        "rig weights",
                        format!("weight of vertex {i}, bone {k} is not finite"),
                    ));
                }
            }
        }
        Ok(Rig { weights, animation })
    }

    pub fn num_bones(&self) -> usize {
        self.weights.ncols()
    }

    /// The rig Jacobian J (3n × 12b) in its structured form.
    pub fn jacobian(&self, mesh: &TetMesh) -> SkinningBasis {
        SkinningBasis::new(mesh.vertices.clone(), &self.weights)
    }
}

/// An orthonormal basis of range(D M J) (3n × ≤ 12b): the displacements that the
/// complementary-dynamics constraint Jᵀ M D u = 0 rules out, for LBS `weights` on `rest`,
/// per-vertex leak weights D and `mass_times` applying M to a flat 3n vector. J's columns are
/// taken in the mesh's centred, scaled frame: the same span, of one size wherever the mesh sits
/// and in any units, so the rank cut-off is relative. None when D M J vanishes.
pub fn constraint_range(
    rest: &[[f64; 3]],
    weights: &Mat<f64>,
    leak: &[f64],
    mass_times: impl Fn(&[f64]) -> Vec<f64>,
) -> Option<Mat<f64>> {
    let spanning = SkinningBasis::normalized(rest.to_vec(), weights);
    let (n3, b12) = (3 * rest.len(), spanning.dim());
    let mut dmj = Mat::<f64>::zeros(n3, b12);
    let mut unit = vec![0.0; b12];
    for j in 0..b12 {
        unit.fill(0.0);
        unit[j] = 1.0;
        let mj = mass_times(&spanning.apply(&unit));
        for i in 0..n3 {
            dmj[(i, j)] = leak[i / 3] * mj[i];
        }
    }
    crate::linalg::dense::orthonormal_range(&dmj, crate::subspace::modes::CONSTRAINT_RANK_TOL)
}

/// Per-bone transforms → skinning coordinates of T_k − [I | 0]: p[12k + 3c + r] = (T_k − [I|0])[r][c]
/// (the layout of [`SkinningBasis`]), so u^r = J p.
pub fn pose_to_coordinates(pose: &[Affine]) -> Vec<f64> {
    let mut p = vec![0.0; 12 * pose.len()];
    for (k, t) in pose.iter().enumerate() {
        for c in 0..4 {
            for r in 0..3 {
                p[12 * k + 3 * c + r] = t[r][c] - IDENTITY[r][c];
            }
        }
    }
    p
}

/// a ∘ b (apply b first).
pub fn compose(a: &Affine, b: &Affine) -> Affine {
    let mut out = [[0.0; 4]; 3];
    for r in 0..3 {
        for c in 0..4 {
            let mut s = if c == 3 { a[r][3] } else { 0.0 };
            for q in 0..3 {
                s += a[r][q] * b[q][c];
            }
            out[r][c] = s;
        }
    }
    out
}

/// The inverse map, or None when the linear part is singular (or not finite).
pub fn invert(a: &Affine) -> Option<Affine> {
    let m = nalgebra::Matrix3::from_fn(|r, c| a[r][c]);
    let inv = m.try_inverse()?;
    if inv.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let t = nalgebra::Vector3::new(a[0][3], a[1][3], a[2][3]);
    let ti = -(inv * t);
    Some(std::array::from_fn(|r| {
        [inv[(r, 0)], inv[(r, 1)], inv[(r, 2)], ti[r]]
    }))
}

/// The map conjugated by the similarity x ↦ s x: s T(x / s), i.e. the same map for coordinates
/// scaled by s (the linear part is unchanged, the translation scales).
pub fn scaled(a: &Affine, s: f64) -> Affine {
    let mut out = *a;
    for row in &mut out {
        row[3] *= s;
    }
    out
}

/// Applies T to a point.
pub fn transform_point(t: &Affine, x: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|r| t[r][0] * x[0] + t[r][1] * x[1] + t[r][2] * x[2] + t[r][3])
}
