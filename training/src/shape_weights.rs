//! A trained shape-space eigenfunction field φ(X, β) as plain numbers: what the trainer writes
//! and romflex's core reads and evaluates, without burn.
//!
//! The field returns m scalar functions of a point X of the shape with parameters β. Function 0
//! is the constant (the Neumann eigenfunction of eigenvalue 0, not learned); the network gives
//! the other m − 1 from the input features of [`ShapeFieldWeights::features`]. The functions
//! span the low eigenspaces; they are not themselves orthonormal on a mesh, so users take a
//! Rayleigh–Ritz step on the mesh they evaluate on.

use crate::weights::{Activation, DenseLayer, mlp, read_json, validate_layers, write_json};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The Rayleigh quotient the field was trained to minimize.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Objective {
    /// ∫|∇φ|² / ∫φ²: Neumann Laplace eigenfunctions.
    Laplace,
    /// ∫(4μ + λ)|∇φ|² / ∫ρφ²: the operator of skinning eigenmodes (H_w, the sum of the linear
    /// stiffness's diagonal blocks) with the lumped mass.
    Elastic,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeFieldWeights {
    /// m, the constant included.
    pub functions: usize,
    pub objective: Objective,
    pub activation: Activation,
    /// x̂ = (X − center)·scale maps the family's bounding box into [−1, 1].
    pub center: [f64; 3],
    pub scale: f64,
    /// β̂ = 2(β − lo)/(hi − lo) − 1 per parameter (a parameter with hi = lo enters as 0).
    pub beta_lo: Vec<f64>,
    pub beta_hi: Vec<f64>,
    /// Fourier feature frequencies b_f: the features are sin(π b_f·x̂) and cos(π b_f·x̂).
    pub frequencies: Vec<[f64; 3]>,
    pub layers: Vec<DenseLayer>,
    /// The shape family the field was trained on, as its trainer described it (opaque here).
    pub family: serde_json::Value,
}

impl ShapeFieldWeights {
    pub fn beta_dim(&self) -> usize {
        self.beta_lo.len()
    }

    /// Width of the network input: x̂, the 2F Fourier features and β̂.
    pub fn input_dim(&self) -> usize {
        3 + 2 * self.frequencies.len() + self.beta_dim()
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::Model(msg));
        if self.functions < 2 {
            return bad(format!(
                "a shape-space field needs ≥ 2 functions (the constant and one learned), got {}",
                self.functions
            ));
        }
        if !(self.scale.is_finite() && self.scale > 0.0)
            || self.center.iter().any(|c| !c.is_finite())
        {
            return bad(format!(
                "input normalization must be finite with a positive scale (center {:?}, scale {})",
                self.center, self.scale
            ));
        }
        if self.beta_lo.len() != self.beta_hi.len() {
            return bad(format!(
                "{} lower and {} upper parameter bounds",
                self.beta_lo.len(),
                self.beta_hi.len()
            ));
        }
        if let Some(i) = (0..self.beta_dim()).find(|&i| {
            !(self.beta_lo[i].is_finite()
                && self.beta_hi[i].is_finite()
                && self.beta_lo[i] <= self.beta_hi[i])
        }) {
            return bad(format!(
                "parameter {i}: bounds [{}, {}] must be finite and ordered",
                self.beta_lo[i], self.beta_hi[i]
            ));
        }
        if self.frequencies.iter().flatten().any(|f| !f.is_finite()) {
            return bad("a Fourier frequency is not finite".into());
        }
        let width = validate_layers(&self.layers, self.input_dim())?;
        if width + 1 != self.functions {
            return bad(format!(
                "the last layer gives {width} outputs; {} functions need {} (the constant is not learned)",
                self.functions,
                self.functions - 1
            ));
        }
        Ok(())
    }

    /// Checks a parameter vector: its length, and that it lies in the trained range (a field
    /// extrapolates poorly, so leaving the range is an error, not a guess).
    pub fn check_beta(&self, beta: &[f64]) -> Result<()> {
        if beta.len() != self.beta_dim() {
            return Err(Error::Config(format!(
                "beta has {} values, the field takes {}",
                beta.len(),
                self.beta_dim()
            )));
        }
        for (i, &b) in beta.iter().enumerate() {
            let (lo, hi) = (self.beta_lo[i], self.beta_hi[i]);
            let slack = 1e-9 * (hi - lo).abs().max(lo.abs()).max(1.0);
            if !(b.is_finite() && b >= lo - slack && b <= hi + slack) {
                return Err(Error::Config(format!(
                    "beta[{i}] = {b} is outside the trained range [{lo}, {hi}]"
                )));
            }
        }
        Ok(())
    }

    /// The network input of point X for normalized parameters `beta_hat` (written to `out`,
    /// length [`Self::input_dim`]).
    pub fn features(&self, x: [f64; 3], beta_hat: &[f64], out: &mut [f64]) {
        let xh = [0, 1, 2].map(|d| (x[d] - self.center[d]) * self.scale);
        out[..3].copy_from_slice(&xh);
        let nf = self.frequencies.len();
        let (sin, rest) = out[3..].split_at_mut(nf);
        let (cos, tail) = rest.split_at_mut(nf);
        // Four frequencies at a time through wide's vectorized sin_cos: libm's is a call per
        // value, and the features took as long as the layers' activations.
        for (freqs, (s, c)) in self
            .frequencies
            .chunks(4)
            .zip(sin.chunks_mut(4).zip(cos.chunks_mut(4)))
        {
            let mut args = [0.0; 4];
            for (a, b) in args.iter_mut().zip(freqs) {
                *a = std::f64::consts::PI * (b[0] * xh[0] + b[1] * xh[1] + b[2] * xh[2]);
            }
            let (sv, cv) = wide::f64x4::new(args).sin_cos();
            s.copy_from_slice(&sv.to_array()[..s.len()]);
            c.copy_from_slice(&cv.to_array()[..c.len()]);
        }
        tail.copy_from_slice(beta_hat);
    }

    /// ∂features/∂X_d for d = 0, 1, 2, written to `out[d·w..(d+1)·w]` (w = [`Self::input_dim`]):
    /// the seeds of forward-mode tangents through the network. Read from the point's
    /// `features` (as [`Self::features`] wrote them), whose sines and cosines are the
    /// derivatives' too: no trigonometry a second time.
    pub fn feature_tangents(&self, features: &[f64], out: &mut [f64]) {
        let width = self.input_dim();
        let nf = self.frequencies.len();
        let pi = std::f64::consts::PI;
        let (sin, cos) = features[3..3 + 2 * nf].split_at(nf);
        for (d, row) in out[..3 * width].chunks_exact_mut(width).enumerate() {
            row.fill(0.0);
            row[d] = self.scale;
            for (f, b) in self.frequencies.iter().enumerate() {
                let da = pi * b[d] * self.scale;
                row[3 + f] = da * cos[f];
                row[3 + nf + f] = -da * sin[f];
            }
        }
    }

    /// Functions 1..m at X in f64, point by point and layer by layer from the definition
    /// (features, dense layers, [`Activation::apply`]): the slow reference that the batched f32
    /// evaluators are checked against.
    pub fn evaluate_f64(&self, x: [f64; 3], beta_hat: &[f64]) -> Vec<f64> {
        let mut h = vec![0.0; self.input_dim()];
        self.features(x, beta_hat, &mut h);
        mlp(&self.layers, self.activation, h, false)
    }

    /// β̂ for a checked β.
    pub fn normalize_beta(&self, beta: &[f64]) -> Vec<f64> {
        beta.iter()
            .enumerate()
            .map(|(i, &b)| {
                let (lo, hi) = (self.beta_lo[i], self.beta_hi[i]);
                if hi > lo {
                    2.0 * (b - lo) / (hi - lo) - 1.0
                } else {
                    0.0
                }
            })
            .collect()
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(self, path)
    }

    /// Reads and validates a field written by [`ShapeFieldWeights::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let w: Self = read_json(path)?;
        w.validate()
            .map_err(|e| Error::Model(format!("{}: {e}", path.display())))?;
        Ok(w)
    }
}
