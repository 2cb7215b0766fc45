//! The neural field in burn: an MLP from normalized positions to 3k basis values, with
//! forward-mode tangents for its input Jacobian (burn 0.22 has no double backward, so a loss on
//! ∂g/∂X cannot come from differentiating a gradient; the tangents are ordinary tensors, and
//! first-order autodiff differentiates through them).

use crate::weights::{Activation, DenseLayer, FieldWeights};
use crate::{Error, Result};
use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

/// Shape of the network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldConfig {
    /// Basis functions k (3k outputs).
    pub k: usize,
    /// Hidden layer width.
    #[serde(default = "default_width")]
    pub width: usize,
    /// Number of hidden layers (LiCROM: 5 of width 60).
    #[serde(default = "default_depth")]
    pub depth: usize,
    #[serde(default = "default_activation")]
    pub activation: Activation,
}

fn default_width() -> usize {
    60
}
fn default_depth() -> usize {
    5
}
fn default_activation() -> Activation {
    Activation::Elu
}

impl FieldConfig {
    pub fn validate(&self) -> Result<()> {
        if self.k == 0 || self.width == 0 || self.depth == 0 {
            return Err(Error::Config(format!(
                "network.k, network.width and network.depth must be positive (got {}, {}, {})",
                self.k, self.width, self.depth
            )));
        }
        if let Activation::Siren { omega0 } = self.activation
            && !(omega0.is_finite() && omega0 > 0.0)
        {
            return Err(Error::Config(format!(
                "network.activation.omega0 must be positive, got {omega0}"
            )));
        }
        Ok(())
    }
}

/// The trainable layers.
#[derive(Module, Debug)]
pub struct FieldNet {
    pub layers: Vec<Linear>,
}

/// The network with what is not trained: activation and input normalization.
#[derive(Debug, Clone)]
pub struct NeuralField {
    pub net: FieldNet,
    pub k: usize,
    pub activation: Activation,
    pub center: [f64; 3],
    pub scale: f64,
}

impl NeuralField {
    /// A freshly initialized field ([`init_layers`]).
    pub fn new(
        config: &FieldConfig,
        center: [f64; 3],
        scale: f64,
        seed: u64,
        device: &Device,
    ) -> Self {
        let mut sizes = vec![3];
        sizes.extend(std::iter::repeat_n(config.width, config.depth));
        sizes.push(3 * config.k);
        let layers = init_layers(&sizes, config.activation, seed, device);
        NeuralField {
            net: FieldNet { layers },
            k: config.k,
            activation: config.activation,
            center,
            scale,
        }
    }

    /// Normalized inputs x̂ = (X − center)·scale as a `[P, 3]` tensor.
    pub fn normalize(&self, points: &[[f64; 3]], device: &Device) -> Tensor<2> {
        let data: Vec<f32> = points
            .iter()
            .flat_map(|x| (0..3).map(move |d| ((x[d] - self.center[d]) * self.scale) as f32))
            .collect();
        Tensor::from_data(TensorData::new(data, [points.len(), 3]), device)
    }

    /// g(x̂) as `[P, 3k]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.net.layers.len() - 1;
        let mut h = x;
        for (l, layer) in self.net.layers.iter().enumerate() {
            let z = layer.forward(h);
            h = if l < last {
                activate(self.activation, z)
            } else {
                z
            };
        }
        h
    }

    /// g(x̂) and its Jacobian with respect to the *physical* position X, by forward-mode
    /// tangents: returns (`[P, 3k]`, `[3P, 3k]`) where row d·P + p of the second is ∂g(X_p)/∂X_d.
    pub fn forward_with_jacobian(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let [p, _] = x.dims();
        let device = x.device();
        // Seed tangents: ∂x̂/∂X_d = scale · e_d, stacked direction-major.
        let mut seed = vec![0f32; 3 * p * 3];
        for d in 0..3 {
            for i in 0..p {
                seed[(d * p + i) * 3 + d] = self.scale as f32;
            }
        }
        let t: Tensor<2> = Tensor::from_data(TensorData::new(seed, [3 * p, 3]), &device);
        forward_tangents(&self.net.layers, self.activation, x, t)
    }
}

/// An MLP's outputs and their forward-mode tangents: `x` is `[P, in]`, `t` stacks D tangent
/// directions of the inputs as `[D·P, in]` (direction-major). Returns `[P, out]` and
/// `[D·P, out]`. Tangents see only the linear part of a layer (dz = dh W) and the activation's
/// slope; both outputs stay in the autodiff graph, so a loss on the tangents trains.
pub fn forward_tangents(
    layers: &[Linear],
    activation: Activation,
    x: Tensor<2>,
    mut t: Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    let directions = t.dims()[0] / x.dims()[0].max(1);
    let last = layers.len() - 1;
    let mut h = x;
    for (l, layer) in layers.iter().enumerate() {
        let z = layer.forward(h);
        let dz = t.matmul(layer.weight.val());
        if l < last {
            let (value, s) = activate_with_slope(activation, z);
            t = dz * s.repeat_dim(0, directions);
            h = value;
        } else {
            t = dz;
            h = z;
        }
    }
    (h, t)
}

/// σ(z). ELU is one fused operation with its own backward on the CPU
/// ([`crate::fused_elu`]); burn's `elu` is a mask select whose forward and backward are
/// several single-threaded passes on flex.
pub fn activate(activation: Activation, z: Tensor<2>) -> Tensor<2> {
    match activation {
        Activation::Elu => crate::fused_elu::elu(z),
        Activation::Siren { omega0 } => z.mul_scalar(omega0).sin(),
    }
}

/// σ(z) and σ'(z) together: ELU's slope is e^{min(z, 0)} (1 for z > 0), the factor its
/// value already needs; SIREN's is ω₀ cos(ω₀ z).
pub fn activate_with_slope(activation: Activation, z: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    match activation {
        Activation::Elu => crate::fused_elu::elu_with_slope(z),
        Activation::Siren { omega0 } => {
            let scaled = z.mul_scalar(omega0);
            (scaled.clone().sin(), scaled.cos().mul_scalar(omega0))
        }
    }
}

impl NeuralField {
    /// The parameters as plain numbers.
    pub fn to_weights(&self) -> Result<FieldWeights> {
        let layers = dense_layers(&self.net.layers)?;
        let w = FieldWeights {
            k: self.k,
            activation: self.activation,
            center: self.center,
            scale: self.scale,
            layers,
        };
        w.validate()?;
        Ok(w)
    }
}

/// Layers of the given widths (`sizes[0]` inputs, …, `sizes[last]` outputs), drawn from their
/// own generator seeded by `seed` (not burn's global one, which concurrent trainings would
/// interleave). ELU: U(±1/√n), burn's Kaiming-uniform default; SIREN: U(±1/n) in the first
/// layer, U(±√(6/n)/ω₀) after (n = fan-in). Biases use the same bounds.
pub fn init_layers(
    sizes: &[usize],
    activation: Activation,
    seed: u64,
    device: &Device,
) -> Vec<Linear> {
    let mut rng = StdRng::seed_from_u64(seed);
    sizes
        .windows(2)
        .enumerate()
        .map(|(l, io)| {
            let n = io[0] as f64;
            let bound = match activation {
                Activation::Elu => 1.0 / n.sqrt(),
                Activation::Siren { .. } if l == 0 => 1.0 / n,
                Activation::Siren { omega0 } => (6.0 / n).sqrt() / omega0,
            };
            let mut draw = |count: usize| -> Vec<f32> {
                (0..count)
                    .map(|_| rng.random_range(-bound..bound) as f32)
                    .collect()
            };
            let weight = Tensor::<2>::from_data(
                TensorData::new(draw(io[0] * io[1]), [io[0], io[1]]),
                device,
            );
            let bias = Tensor::<1>::from_data(TensorData::new(draw(io[1]), [io[1]]), device);
            Linear {
                weight: Param::from_tensor(weight),
                bias: Some(Param::from_tensor(bias)),
            }
        })
        .collect()
}

/// The layers' parameters as plain numbers.
pub fn dense_layers(layers: &[Linear]) -> Result<Vec<DenseLayer>> {
    layers
        .iter()
        .map(|layer| {
            let [inputs, outputs] = layer.weight.val().dims();
            let weight = to_f32(layer.weight.val().into_data())?;
            let bias = match &layer.bias {
                Some(b) => to_f32(b.val().into_data())?,
                None => vec![0.0; outputs],
            };
            Ok(DenseLayer {
                inputs,
                outputs,
                weight,
                bias,
            })
        })
        .collect()
}

/// Plain-number layers as burn layers on `device` (the inverse of [`dense_layers`]).
pub fn linear_layers(layers: &[DenseLayer], device: &Device) -> Vec<Linear> {
    layers
        .iter()
        .map(|l| Linear {
            weight: Param::from_tensor(Tensor::from_data(
                TensorData::new(l.weight.clone(), [l.inputs, l.outputs]),
                device,
            )),
            bias: Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(l.bias.clone(), [l.outputs]),
                device,
            ))),
        })
        .collect()
}

/// A tensor's values as f32 (the dtype the field is trained in).
pub fn to_f32(data: TensorData) -> Result<Vec<f32>> {
    data.try_into_vec_as::<f32>()
        .map_err(|e| Error::Model(format!("reading tensor data: {e:?}")))
}
