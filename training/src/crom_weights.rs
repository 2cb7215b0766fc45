//! A trained CROM model (Chen et al., ICLR 2023) as plain numbers: what the trainer writes and
//! romflex's core reads and evaluates, without burn.
//!
//! The decoder is an MLP g(X, q): R^{3 + r} → R³, the displacement of the material point X for
//! the latent q ∈ R^r: u = s_u · g([x̂, q̂]), x̂ = (X − center)·scale, q̂ = q (the encoder's
//! output is already O(1)), s_u = `displacement_scale`. Unlike LiCROM's linear field
//! u = Σ g_i(X) q_i, g is nonlinear in q, so a few latents can hold motion (rotations, twists)
//! that a linear basis needs many vectors for. The encoder (PointNet-style: a per-point MLP on
//! (x̂, û), mean pooled, then a head MLP to q) maps a whole snapshot to q; the core's online
//! dynamics do not need it (the initial latent comes from a Gauss–Newton projection), so it is
//! optional in the file.

use crate::weights::{Activation, DenseLayer, mlp, read_json, validate_layers, write_json};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The snapshot encoder: per-point layers on (x̂, û) (6 inputs), mean over the points, head
/// layers to r.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CromEncoder {
    pub point_layers: Vec<DenseLayer>,
    pub head_layers: Vec<DenseLayer>,
}

/// Which rigid motion a model's latent carries outside the network (`[network] frame`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameKind {
    /// The network decodes the whole displacement (CROM as published).
    #[default]
    None,
    /// A rotation about the pins' centroid (a ball joint): 3 more latents.
    Rotation,
    /// A rotation about the rest centre of mass and a translation (a free body): 6 more.
    Rigid,
}

/// Rigid motion applied exactly around the network's deformation: the position of X is
/// pivot + t + R(ω)(X − pivot + g(X, q)), with ω ∈ R³ (a rotation vector, the exponential map)
/// and t ∈ R³ (when `translation`) leading the latent, then the network's r latents. The network
/// was trained on snapshots with their best-fit rigid motion removed, so it holds only the
/// deformation in the body's own frame; a rotated body then costs no strain, where a decoder of
/// the whole displacement pays its strain error on every rotated shape.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CromFrame {
    /// The rotation's fixed point at rest (the pins' centroid, or the rest centre of mass).
    pub pivot: [f64; 3],
    /// Whether a translation follows the rotation in the latent (free bodies).
    pub translation: bool,
}

impl CromFrame {
    /// Latents the frame adds ahead of the network's: 3 for ω, 3 more for t.
    pub fn latents(&self) -> usize {
        if self.translation { 6 } else { 3 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CromWeights {
    /// r, the latent dimension.
    pub latent: usize,
    pub activation: Activation,
    /// x̂ = (X − center)·scale maps the training points' bounding box into [−1, 1].
    pub center: [f64; 3],
    pub scale: f64,
    /// u = displacement_scale · (decoder output); the training snapshots' largest |u|.
    pub displacement_scale: f64,
    pub decoder: Vec<DenseLayer>,
    #[serde(default)]
    pub encoder: Option<CromEncoder>,
    /// Rigid motion outside the network (absent: the network decodes everything).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<CromFrame>,
}

/// Forward-mode scratch of one point's decoder evaluation (reused across points).
#[derive(Debug, Default, Clone)]
pub struct DecodeScratch {
    h: Vec<f64>,
    next: Vec<f64>,
    dh: Vec<f64>,
    dnext: Vec<f64>,
}

impl CromWeights {
    /// The whole latent's size: the frame's latents, then the network's r.
    pub fn latent_size(&self) -> usize {
        self.frame.map_or(0, |f| f.latents()) + self.latent
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::Model(msg));
        if self.latent == 0 {
            return bad("a CROM model needs a latent dimension r ≥ 1".into());
        }
        if !(self.scale.is_finite() && self.scale > 0.0)
            || self.center.iter().any(|c| !c.is_finite())
        {
            return bad(format!(
                "input normalization must be finite with a positive scale (center {:?}, scale {})",
                self.center, self.scale
            ));
        }
        if !(self.displacement_scale.is_finite() && self.displacement_scale > 0.0) {
            return bad(format!(
                "displacement_scale must be positive and finite, got {}",
                self.displacement_scale
            ));
        }
        if let Activation::Siren { omega0 } = self.activation
            && !(omega0.is_finite() && omega0 > 0.0)
        {
            return bad(format!(
                "SIREN ω₀ must be positive and finite, got {omega0}"
            ));
        }
        if let Some(frame) = &self.frame
            && frame.pivot.iter().any(|c| !c.is_finite())
        {
            return bad(format!("frame.pivot must be finite, got {:?}", frame.pivot));
        }
        let out = validate_layers(&self.decoder, 3 + self.latent)
            .map_err(|e| Error::Model(format!("decoder: {e}")))?;
        if out != 3 {
            return bad(format!(
                "the decoder's last layer gives {out} outputs, a displacement needs 3"
            ));
        }
        if let Some(enc) = &self.encoder {
            let width = validate_layers(&enc.point_layers, 6)
                .map_err(|e| Error::Model(format!("encoder point layers: {e}")))?;
            let r = validate_layers(&enc.head_layers, width)
                .map_err(|e| Error::Model(format!("encoder head layers: {e}")))?;
            if r != self.latent {
                return bad(format!(
                    "the encoder gives {r} latents, the decoder takes {}",
                    self.latent
                ));
            }
        }
        Ok(())
    }

    /// u(X, q) and, when `jacobian` is given (3 × r, row-major), ∂u/∂q by forward-mode tangents
    /// along the r latent directions (exact, not differenced). f64 throughout.
    pub fn decode(
        &self,
        x: [f64; 3],
        q: &[f64],
        jacobian: Option<&mut [f64]>,
        scratch: &mut DecodeScratch,
    ) -> [f64; 3] {
        let r = self.latent;
        debug_assert_eq!(q.len(), r);
        let with_tangents = jacobian.is_some();
        let s = scratch;
        s.h.clear();
        s.h.extend((0..3).map(|d| (x[d] - self.center[d]) * self.scale));
        s.h.extend_from_slice(q);
        if with_tangents {
            // Tangent j (row j of dh) is the unit vector of input 3 + j.
            let width = 3 + r;
            s.dh.clear();
            s.dh.resize(r * width, 0.0);
            for j in 0..r {
                s.dh[j * width + 3 + j] = 1.0;
            }
        }
        let last = self.decoder.len() - 1;
        for (l, layer) in self.decoder.iter().enumerate() {
            let (n_in, n_out) = (layer.inputs, layer.outputs);
            s.next.clear();
            s.next.extend(layer.bias.iter().map(|&b| b as f64));
            for (i, &hi) in s.h.iter().enumerate() {
                let row = &layer.weight[i * n_out..(i + 1) * n_out];
                for (o, &w) in row.iter().enumerate() {
                    s.next[o] += hi * w as f64;
                }
            }
            if with_tangents {
                s.dnext.clear();
                s.dnext.resize(r * n_out, 0.0);
                for j in 0..r {
                    let dh = &s.dh[j * n_in..(j + 1) * n_in];
                    let dz = &mut s.dnext[j * n_out..(j + 1) * n_out];
                    for (i, &d) in dh.iter().enumerate() {
                        if d != 0.0 {
                            let row = &layer.weight[i * n_out..(i + 1) * n_out];
                            for (o, &w) in row.iter().enumerate() {
                                dz[o] += d * w as f64;
                            }
                        }
                    }
                }
            }
            if l < last {
                for o in 0..n_out {
                    let z = s.next[o];
                    if with_tangents {
                        let (value, slope) = self.activation.apply_and_slope(z);
                        for j in 0..r {
                            s.dnext[j * n_out + o] *= slope;
                        }
                        s.next[o] = value;
                    } else {
                        s.next[o] = self.activation.apply(z);
                    }
                }
            }
            std::mem::swap(&mut s.h, &mut s.next);
            if with_tangents {
                std::mem::swap(&mut s.dh, &mut s.dnext);
            }
        }
        let su = self.displacement_scale;
        if let Some(jac) = jacobian {
            for c in 0..3 {
                for j in 0..r {
                    jac[c * r + j] = su * s.dh[j * 3 + c];
                }
            }
        }
        [su * s.h[0], su * s.h[1], su * s.h[2]]
    }

    /// The encoder's latent of a snapshot: `points` (rest positions) with their displacements.
    pub fn encode(&self, points: &[[f64; 3]], displacements: &[[f64; 3]]) -> Result<Vec<f64>> {
        let enc = self
            .encoder
            .as_ref()
            .ok_or_else(|| Error::Model("this model file has no encoder".into()))?;
        if points.len() != displacements.len() || points.is_empty() {
            return Err(Error::Data(format!(
                "encode: {} points and {} displacements (need the same, ≥ 1)",
                points.len(),
                displacements.len()
            )));
        }
        let mut pooled: Vec<f64> = Vec::new();
        for (p, u) in points.iter().zip(displacements) {
            let mut input = Vec::with_capacity(6);
            input.extend((0..3).map(|d| (p[d] - self.center[d]) * self.scale));
            input.extend((0..3).map(|d| u[d] / self.displacement_scale));
            let h = mlp(&enc.point_layers, self.activation, input, true);
            if pooled.is_empty() {
                pooled = vec![0.0; h.len()];
            }
            for (a, b) in pooled.iter_mut().zip(&h) {
                *a += b / points.len() as f64;
            }
        }
        Ok(mlp(&enc.head_layers, self.activation, pooled, false))
    }

    /// Writes the model as JSON (f32 parameters print and parse back bit-exactly).
    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(self, path)
    }

    /// Reads and validates a model written by [`CromWeights::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let w: Self = read_json(path)?;
        w.validate()
            .map_err(|e| Error::Model(format!("{}: {e}", path.display())))?;
        Ok(w)
    }
}
