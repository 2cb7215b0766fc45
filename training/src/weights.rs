//! A trained neural displacement field as plain numbers: what the trainer writes and what
//! romflex's core reads and evaluates, without burn. The field is an MLP g: R³ → R^{3k}; the
//! displacement it represents is u(X) = Σ_i g_i(X) q_i with g_i(X) ∈ R³.

use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Hidden-layer nonlinearity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Activation {
    /// ELU with α = 1 (LiCROM's choice).
    Elu,
    /// SIREN: sin(ω₀ z) (Sitzmann et al. 2020), ω₀ = 30 by convention.
    Siren { omega0: f64 },
}

impl Activation {
    /// σ(z) in f64.
    pub fn apply(self, z: f64) -> f64 {
        match self {
            Activation::Elu => {
                if z > 0.0 {
                    z
                } else {
                    z.exp_m1()
                }
            }
            Activation::Siren { omega0 } => (omega0 * z).sin(),
        }
    }

    /// (σ(z), σ′(z)) in f64 from one transcendental evaluation (ELU: eᶻ − 1 and eᶻ share
    /// `exp_m1`), for forward-mode tangents through a layer: σ is the same value as
    /// [`Activation::apply`].
    pub fn apply_and_slope(self, z: f64) -> (f64, f64) {
        match self {
            Activation::Elu => {
                if z > 0.0 {
                    (z, 1.0)
                } else {
                    let e = z.exp_m1();
                    (e, e + 1.0)
                }
            }
            Activation::Siren { omega0 } => {
                let (s, c) = (omega0 * z).sin_cos();
                (s, omega0 * c)
            }
        }
    }
}

/// One dense layer, y = x W + b, W stored row-major as `inputs × outputs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DenseLayer {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// The whole field: input normalization, layers, activation. Output component `c * k + i` is
/// the c-th coordinate of basis function g_i.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldWeights {
    /// Number of basis functions k (the network has 3k outputs).
    pub k: usize,
    pub activation: Activation,
    /// Inputs are mapped to x̂ = (X − center)·scale, the training points' bounding box to
    /// [−1, 1] along its longest side (one scale for all axes keeps the shape undistorted).
    pub center: [f64; 3],
    pub scale: f64,
    pub layers: Vec<DenseLayer>,
}

impl FieldWeights {
    /// Checks the layer chain (3 → … → 3k), sizes and finiteness.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::Model(msg));
        if self.k == 0 {
            return bad("k must be positive".into());
        }
        if !(self.scale.is_finite() && self.scale > 0.0)
            || self.center.iter().any(|c| !c.is_finite())
        {
            return bad(format!(
                "input normalization must be finite with a positive scale (center {:?}, scale {})",
                self.center, self.scale
            ));
        }
        if let Activation::Siren { omega0 } = self.activation
            && !(omega0.is_finite() && omega0 > 0.0)
        {
            return bad(format!(
                "SIREN ω₀ must be positive and finite, got {omega0}"
            ));
        }
        let width = validate_layers(&self.layers, 3)?;
        if self.k.checked_mul(3) != Some(width) {
            return bad(format!(
                "the last layer gives {width} outputs, a field of k = {} needs {}",
                self.k,
                3 * self.k
            ));
        }
        Ok(())
    }

    /// g at each point, in f64: `points.len() × 3k`, row-major (row p, column c·k + i).
    /// Plain loops (`mlp`); callers parallelize over chunks of points.
    pub fn evaluate(&self, points: &[[f64; 3]]) -> Vec<f64> {
        let mut result = Vec::with_capacity(points.len() * 3 * self.k);
        for x in points {
            let h = (0..3)
                .map(|d| (x[d] - self.center[d]) * self.scale)
                .collect();
            result.extend(mlp(&self.layers, self.activation, h, false));
        }
        result
    }

    /// Writes the field as JSON (f32 parameters print and parse back bit-exactly).
    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(self, path)
    }

    /// Reads and validates a field written by [`FieldWeights::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let w: Self = read_json(path)?;
        w.validate()
            .map_err(|e| Error::Model(format!("{}: {e}", path.display())))?;
        Ok(w)
    }

    /// Parses and validates model JSON; `origin` names the source in errors.
    pub fn parse(origin: &str, text: &str) -> Result<Self> {
        let w: Self = parse_json(origin, text)?;
        w.validate()
            .map_err(|e| Error::Model(format!("{origin}: {e}")))?;
        Ok(w)
    }
}

/// Writes a model as JSON.
pub(crate) fn write_json(value: &impl serde::Serialize, path: &Path) -> Result<()> {
    let text = serde_json::to_string(value).map_err(|e| Error::Model(e.to_string()))?;
    std::fs::write(path, text).map_err(|e| Error::Io(path.display().to_string(), e))
}

/// Reads a model's JSON, naming the file (and line) in errors.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).map_err(|e| Error::Io(path.display().to_string(), e))?;
    parse_json(&path.display().to_string(), &text)
}

/// Parses a model's JSON; `origin` names the source in errors.
pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(origin: &str, text: &str) -> Result<T> {
    serde_json::from_str(text).map_err(|e| {
        Error::Model(format!(
            "{origin}: line {}, column {}: {e}",
            e.line(),
            e.column()
        ))
    })
}

/// Checks that `layers` chain from `inputs` values (sizes agree, parameters finite) and returns
/// the width of the last one.
pub fn validate_layers(layers: &[DenseLayer], inputs: usize) -> Result<usize> {
    let bad = |msg: String| Err(Error::Model(msg));
    if layers.is_empty() {
        return bad("the field has no layers".into());
    }
    let mut width = inputs;
    for (l, layer) in layers.iter().enumerate() {
        if layer.inputs != width {
            return bad(format!(
                "layer {l} takes {} inputs but the previous layer gives {width}",
                layer.inputs
            ));
        }
        if layer.inputs.checked_mul(layer.outputs) != Some(layer.weight.len())
            || layer.bias.len() != layer.outputs
        {
            return bad(format!(
                "layer {l}: {} weights and {} biases for a {}×{} layer",
                layer.weight.len(),
                layer.bias.len(),
                layer.inputs,
                layer.outputs
            ));
        }
        if layer
            .weight
            .iter()
            .chain(&layer.bias)
            .any(|v| !v.is_finite())
        {
            return bad(format!("layer {l} has a non-finite parameter"));
        }
        width = layer.outputs;
    }
    Ok(width)
}

/// A plain MLP in f64, from the layers' definition: LiCROM's field, CROM's encoder and the
/// shape-space field's reference evaluation. `activate_last` also applies σ after the last
/// layer (the CROM encoder's per-point features are activated before pooling). One buffer for
/// the next layer's values, swapped with `h`: LiCROM's basis build calls this per vertex.
pub(crate) fn mlp(
    layers: &[DenseLayer],
    activation: Activation,
    mut h: Vec<f64>,
    activate_last: bool,
) -> Vec<f64> {
    let last = layers.len() - 1;
    let widest = layers.iter().map(|l| l.outputs).max().unwrap_or(0);
    let mut next = Vec::with_capacity(widest);
    for (l, layer) in layers.iter().enumerate() {
        next.clear();
        next.extend(layer.bias.iter().map(|&b| b as f64));
        for (i, &hi) in h.iter().enumerate() {
            let row = &layer.weight[i * layer.outputs..(i + 1) * layer.outputs];
            for (o, &w) in row.iter().enumerate() {
                next[o] += hi * w as f64;
            }
        }
        if l < last || activate_last {
            for v in next.iter_mut() {
                *v = activation.apply(*v);
            }
        }
        std::mem::swap(&mut h, &mut next);
    }
    h
}
