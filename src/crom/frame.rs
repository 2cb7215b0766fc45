//! Rigid motion outside the network: a CROM decoder whose latent leads with a rotation vector ω
//! (and, for free bodies, a translation t) that are applied exactly,
//!
//!   x(X, q) = p + t + R(ω) (X − p + d(X, q_d)),    q = [ω, t, q_d],
//!
//! around an inner decoder d of the deformation in the body's own frame. Trained on snapshots
//! whose best-fit rigid motion was removed first ([`remove_rigid_motion`]), the network never
//! has to hold a rotated shape, so a turned body costs it neither reconstruction nor strain
//! error: the elastic energy of R(I + ∇d) is that of I + ∇d for every rotation-invariant
//! material. ω is the exponential map's coordinate, smooth for |ω| < 2π; past a half turn
//! the latent integrator moves it to the equivalent |ω′| < π after each step
//! ([`LatentDecoder::recenter`]), so a body may keep spinning. Its Jacobian is the right
//! Jacobian of SO(3) (written out here: nalgebra offers the map, not its derivative).

use super::decoder::{LatentDecoder, NeuralDecoder, pin_flags};
use crate::error::{Error, Result};
use crate::linalg::small::polar_rotation;
use nalgebra::{Matrix3, Rotation3, Vector3};
use romflex_training::{CromFrame, CromWeights, DecodeScratch, FrameKind};
use std::sync::Arc;

/// A decoder with a rigid frame around an inner one; pinned vertices decode to zero.
pub struct FramedDecoder<D> {
    inner: D,
    frame: CromFrame,
    rest: Vec<[f64; 3]>,
    pinned: Vec<bool>,
}

impl<D: LatentDecoder> FramedDecoder<D> {
    pub fn new(
        inner: D,
        frame: CromFrame,
        rest: Vec<[f64; 3]>,
        pinned: Option<&[bool]>,
    ) -> Result<Self> {
        if inner.num_vertices() != rest.len() {
            return Err(Error::param(
                "subspace",
                format!(
                    "the inner decoder has {} vertices, the frame {}",
                    inner.num_vertices(),
                    rest.len()
                ),
            ));
        }
        if frame.pivot.iter().any(|c| !c.is_finite()) {
            return Err(Error::param("frame.pivot", "must be finite"));
        }
        let pinned = pin_flags(pinned, rest.len())?;
        Ok(FramedDecoder {
            inner,
            frame,
            rest,
            pinned,
        })
    }

    /// R(ω) and the translation at q.
    fn motion(&self, q: &[f64]) -> (Matrix3<f64>, Matrix3<f64>, Vector3<f64>) {
        let omega = Vector3::new(q[0], q[1], q[2]);
        let t = if self.frame.translation {
            Vector3::new(q[3], q[4], q[5])
        } else {
            Vector3::zeros()
        };
        let (r, jr) = rotation_and_right_jacobian(&omega);
        (r, jr, t)
    }

    /// One vertex's displacement from its deformation `d` and, with `jac`, its 3 × r Jacobian
    /// from the inner one (3 × r_d, row-major).
    #[allow(clippy::too_many_arguments)]
    fn apply(
        &self,
        v: usize,
        d: [f64; 3],
        rot: &Matrix3<f64>,
        jr: &Matrix3<f64>,
        t: &Vector3<f64>,
        inner_jac: Option<&[f64]>,
        jac: Option<&mut [f64]>,
    ) -> [f64; 3] {
        let k = self.frame.latents();
        let rd = self.inner.latent_dim();
        let r = k + rd;
        if self.pinned[v] {
            if let Some(j) = jac {
                j.fill(0.0);
            }
            return [0.0; 3];
        }
        let p = Vector3::from(self.frame.pivot);
        let x0 = Vector3::from(self.rest[v]);
        let y = x0 - p + Vector3::from(d);
        let u = p + t + rot * y - x0;
        if let (Some(jac), Some(ij)) = (jac, inner_jac) {
            // ∂(R y)/∂ω = −R [y]× J_r(ω); ∂u/∂t = I; ∂u/∂q_d = R ∂d/∂q_d.
            let dw = -rot * y.cross_matrix() * jr;
            for c in 0..3 {
                let row = &mut jac[c * r..(c + 1) * r];
                for a in 0..3 {
                    row[a] = dw[(c, a)];
                }
                if self.frame.translation {
                    for a in 0..3 {
                        row[3 + a] = if a == c { 1.0 } else { 0.0 };
                    }
                }
                for j in 0..rd {
                    row[k + j] = (0..3).map(|e| rot[(c, e)] * ij[e * rd + j]).sum();
                }
            }
        }
        [u.x, u.y, u.z]
    }
}

impl<D: LatentDecoder> LatentDecoder for FramedDecoder<D> {
    fn latent_dim(&self) -> usize {
        self.frame.latents() + self.inner.latent_dim()
    }

    fn num_vertices(&self) -> usize {
        self.rest.len()
    }

    fn displacement(
        &self,
        v: usize,
        q: &[f64],
        jacobian: Option<&mut [f64]>,
        scratch: &mut DecodeScratch,
    ) -> [f64; 3] {
        let k = self.frame.latents();
        let (rot, jr, t) = self.motion(q);
        let mut inner_jac = jacobian
            .as_ref()
            .map(|_| vec![0.0; 3 * self.inner.latent_dim()]);
        let d = self
            .inner
            .displacement(v, &q[k..], inner_jac.as_deref_mut(), scratch);
        self.apply(v, d, &rot, &jr, &t, inner_jac.as_deref(), jacobian)
    }

    /// Past a half turn, ω goes to ω(1 − 2π/|ω|), the same rotation with |ω′| < π, and ω̇ to
    /// J_r(ω′)⁻¹ J_r(ω) ω̇, the same angular velocity: the exponential map's Jacobian is
    /// singular at |ω| = 2π, which a body that keeps spinning would otherwise reach.
    fn recenter(&self, q: &mut [f64], qdot: &mut [f64]) -> bool {
        let omega = Vector3::new(q[0], q[1], q[2]);
        let theta = omega.norm();
        if theta <= std::f64::consts::PI {
            return false;
        }
        let turned = omega * (1.0 - 2.0 * std::f64::consts::PI / theta);
        let (_, jr) = rotation_and_right_jacobian(&omega);
        let (_, jr_turned) = rotation_and_right_jacobian(&turned);
        // J_r is invertible for |ω′| < π (its singular values are 1 and |sin(θ/2)/(θ/2)|).
        let Some(inverse) = jr_turned.try_inverse() else {
            return false;
        };
        let rate = inverse * jr * Vector3::new(qdot[0], qdot[1], qdot[2]);
        q[..3].copy_from_slice(turned.as_slice());
        qdot[..3].copy_from_slice(rate.as_slice());
        true
    }

    fn decode_many(
        &self,
        vertices: &[usize],
        q: &[f64],
        jacobians: Option<&mut [f64]>,
    ) -> Vec<[f64; 3]> {
        let k = self.frame.latents();
        let rd = self.inner.latent_dim();
        let r = k + rd;
        let (rot, jr, t) = self.motion(q);
        let mut inner_jac = jacobians
            .as_ref()
            .map(|_| vec![0.0; 3 * rd * vertices.len()]);
        let d = self
            .inner
            .decode_many(vertices, &q[k..], inner_jac.as_deref_mut());
        match jacobians {
            Some(jac) => {
                let ij = inner_jac.expect("allocated with the Jacobians");
                vertices
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| {
                        self.apply(
                            v,
                            d[i],
                            &rot,
                            &jr,
                            &t,
                            Some(&ij[3 * rd * i..3 * rd * (i + 1)]),
                            Some(&mut jac[3 * r * i..3 * r * (i + 1)]),
                        )
                    })
                    .collect()
            }
            None => vertices
                .iter()
                .enumerate()
                .map(|(i, &v)| self.apply(v, d[i], &rot, &jr, &t, None, None))
                .collect(),
        }
    }
}

/// R = exp([ω]×) and the right Jacobian J_r(ω) = I − (1 − cos θ)/θ² [ω]× + (θ − sin θ)/θ³ [ω]×²,
/// so that R(ω + δ) = R(ω) exp([J_r δ]×) to first order. Taylor series below θ = 1e-4, where
/// the closed forms cancel.
fn rotation_and_right_jacobian(omega: &Vector3<f64>) -> (Matrix3<f64>, Matrix3<f64>) {
    let theta2 = omega.norm_squared();
    let theta = theta2.sqrt();
    let (a, b) = if theta < 1e-4 {
        (0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
    } else {
        (
            (1.0 - theta.cos()) / theta2,
            (theta - theta.sin()) / (theta2 * theta),
        )
    };
    let w = omega.cross_matrix();
    let jr = Matrix3::identity() - w * a + w * w * b;
    (Rotation3::new(*omega).into_inner(), jr)
}

/// The decoder a model file describes at a mesh's rest vertices: its network, wrapped in its
/// rigid frame when it has one. Pinned vertices decode to zero. A rotation frame on a body with
/// no pins is refused: it would hold the body at its pivot.
pub fn model_decoder(
    weights: &CromWeights,
    rest: &[[f64; 3]],
    pinned: Option<&[bool]>,
) -> Result<Arc<dyn LatentDecoder>> {
    if weights.frame.is_some_and(|f| !f.translation)
        && !pinned.is_some_and(|p| p.iter().any(|&x| x))
    {
        return Err(Error::param(
            "subspace.model",
            "a rotation-frame model turns about its pivot, a ball joint, and this body has no \
             pins: train a free body with [network] frame = \"rigid\"",
        ));
    }
    Ok(match weights.frame {
        None => Arc::new(NeuralDecoder::new(weights.clone(), rest.to_vec(), pinned)?),
        Some(frame) => {
            let inner = NeuralDecoder::new(weights.clone(), rest.to_vec(), None)?;
            Arc::new(FramedDecoder::new(inner, frame, rest.to_vec(), pinned)?)
        }
    })
}

/// The frame of `kind` for a training set: the pivot is the pinned points' centroid for a
/// rotation (a ball joint; error without pins) and the rest centre of mass for a rigid frame.
pub fn training_frame(
    kind: FrameKind,
    points: &[[f64; 3]],
    weights: &[f64],
    pinned: Option<&[bool]>,
) -> Result<Option<CromFrame>> {
    let centroid = |select: &dyn Fn(usize) -> bool, w: &dyn Fn(usize) -> f64| {
        let (mut c, mut total) = (Vector3::zeros(), 0.0);
        for (i, p) in points.iter().enumerate().filter(|&(i, _)| select(i)) {
            c += Vector3::from(*p) * w(i);
            total += w(i);
        }
        (total > 0.0).then(|| c / total)
    };
    if weights.len() != points.len() || pinned.is_some_and(|p| p.len() != points.len()) {
        return Err(Error::param(
            "network.frame",
            format!(
                "{} points, {} weights and {} pin flags: the frame needs one of each per point",
                points.len(),
                weights.len(),
                pinned.map_or(points.len(), |p| p.len())
            ),
        ));
    }
    match kind {
        FrameKind::None => Ok(None),
        FrameKind::Rotation => {
            let pins = rotation_pins(pinned)?;
            let pivot = centroid(&|i| pins[i], &|_| 1.0).expect("some vertex is pinned");
            Ok(Some(CromFrame {
                pivot: pivot.into(),
                translation: false,
            }))
        }
        FrameKind::Rigid => {
            let pivot = centroid(&|_| true, &|i| weights[i]).ok_or_else(|| {
                Error::param("network.frame", "the training points carry no mass")
            })?;
            Ok(Some(CromFrame {
                pivot: pivot.into(),
                translation: true,
            }))
        }
    }
}

/// The pin flags a rotation frame turns about: an error naming `network.frame` when nothing is
/// pinned (checked before the snapshots are simulated, and again by [`training_frame`]).
pub fn rotation_pins(pinned: Option<&[bool]>) -> Result<&[bool]> {
    pinned.filter(|p| p.iter().any(|&x| x)).ok_or_else(|| {
        Error::param(
            "network.frame",
            "\"rotation\" turns about the pins' centroid: the training scenes pin nothing \
             (use \"rigid\" for a free body)",
        )
    })
}

/// The displacement `u` (flat 3n) with its best-fit rigid motion in `frame` removed, the
/// deformation d = Rᵀ(x − c) − (X − p) the network is trained on: R is the polar rotation of
/// Σ_i w_i (x_i − c)(X_i − p)ᵀ (Kabsch in the `weights` norm), with c = p about a fixed
/// pivot and c the deformed centre of mass for a free body. Returns d, R and the
/// translation c − p.
pub fn remove_rigid_motion(
    frame: &CromFrame,
    points: &[[f64; 3]],
    weights: &[f64],
    u: &[f64],
) -> Result<(Vec<f64>, Matrix3<f64>, Vector3<f64>)> {
    let p = Vector3::from(frame.pivot);
    let x =
        |i: usize| Vector3::from(points[i]) + Vector3::new(u[3 * i], u[3 * i + 1], u[3 * i + 2]);
    let t = if frame.translation {
        let total: f64 = weights.iter().sum();
        let c: Vector3<f64> = (0..points.len())
            .map(|i| x(i) * weights[i])
            .sum::<Vector3<f64>>()
            / total;
        c - p
    } else {
        Vector3::zeros()
    };
    let mut a = Matrix3::zeros();
    for (i, point) in points.iter().enumerate() {
        a += (x(i) - p - t) * (Vector3::from(*point) - p).transpose() * weights[i];
    }
    let rot = polar_rotation(&a).ok_or_else(|| {
        Error::param(
            "snapshots",
            "a frame's best-fit rotation is undefined (non-finite displacements)",
        )
    })?;
    let mut d = vec![0.0; u.len()];
    for (i, point) in points.iter().enumerate() {
        let di = rot.transpose() * (x(i) - p - t) - (Vector3::from(*point) - p);
        d[3 * i..3 * i + 3].copy_from_slice(di.as_slice());
    }
    Ok((d, rot, t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::crom::decoder::LinearDecoder;

    #[test]
    fn recentering_keeps_the_positions_and_velocities() {
        let rest: Vec<[f64; 3]> = (0..6)
            .map(|i| [0.2 * i as f64, 0.1 * (i % 2) as f64, 0.05 * (i % 3) as f64])
            .collect();
        let basis = faer::Mat::from_fn(18, 2, |i, j| ((i * 7 + j * 3) % 5) as f64 * 0.01);
        let frame = CromFrame {
            pivot: [0.3, 0.05, 0.02],
            translation: true,
        };
        let dec =
            FramedDecoder::new(LinearDecoder::new(basis).unwrap(), frame, rest, None).unwrap();
        let all: Vec<usize> = (0..6).collect();
        let r = dec.latent_dim();
        let mut q = vec![2.0, -2.5, 1.5, 0.1, 0.2, -0.3, 0.4, -0.2];
        let mut qdot = vec![0.7, 0.3, -1.1, 0.5, 0.0, 0.2, -0.3, 0.1];
        let state = |q: &[f64], qdot: &[f64]| {
            let mut jac = vec![0.0; 3 * r * all.len()];
            let u = dec.decode_many(&all, q, Some(&mut jac));
            let v: Vec<f64> = (0..all.len() * 3)
                .map(|row| (0..r).map(|k| jac[row * r + k] * qdot[k]).sum())
                .collect();
            (u, v)
        };
        let (u0, v0) = state(&q, &qdot);
        let before: f64 = q[..3].iter().map(|w| w * w).sum::<f64>().sqrt();
        dec.recenter(&mut q, &mut qdot);
        let after: f64 = q[..3].iter().map(|w| w * w).sum::<f64>().sqrt();
        assert!(before > std::f64::consts::PI && after < std::f64::consts::PI);
        assert!((before + after - 2.0 * std::f64::consts::PI).abs() < 1e-12);
        let (u1, v1) = state(&q, &qdot);
        for (a, b) in u0.iter().flatten().zip(u1.iter().flatten()) {
            assert!((a - b).abs() < 1e-13, "{a} vs {b}");
        }
        for (a, b) in v0.iter().zip(&v1) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
    }

    #[test]
    fn the_right_jacobian_is_the_derivative_of_the_rotation() {
        let y = Vector3::new(0.3, -0.7, 0.2);
        for omega in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(3e-5, -1e-5, 2e-5),
            Vector3::new(0.4, 1.1, -0.6),
            Vector3::new(-2.0, 1.5, 1.0),
        ] {
            let (r, jr) = rotation_and_right_jacobian(&omega);
            let analytic = -r * y.cross_matrix() * jr;
            let h = 1e-6;
            for a in 0..3 {
                let mut e = Vector3::zeros();
                e[a] = h;
                let fd =
                    (Rotation3::new(omega + e) * y - Rotation3::new(omega - e) * y) / (2.0 * h);
                let err = (fd - analytic.column(a)).norm();
                assert!(err < 1e-9, "ω = {omega:?}, column {a}: {err:e}");
            }
        }
    }
}
