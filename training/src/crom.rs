//! CROM training (Chen et al., ICLR 2023): an autoencoder over snapshot frames whose decoder is
//! a continuous field g(X, q).
//!
//! - Encoder (PointNet-style): a per-point MLP on (x̂, u/s_u) at a fixed, evenly strided subset
//!   of the points (`encoder_points`), mean pooled, then a head MLP to q ∈ R^r. Mean pooling
//!   makes q independent of the point order; the fixed subset makes it deterministic.
//! - Decoder: an MLP on [x̂, q] to u/s_u, s_u the snapshots' largest |u|, evaluated at a fresh
//!   random subset of points per minibatch (`decoder_points` per frame): the decoder is a field,
//!   so it never needs all points at once.
//! - Loss: the mass-weighted relative reconstruction error Σ_p w_p|g − u|² / Σ_p w_p|u|² of the
//!   batch, Adam with an exponentially decaying learning rate.
//!
//! The same [`TrainingSet`] as LiCROM (points, masses, frames), so both train from one dataset.

use crate::checkpoint;
use crate::crom_weights::{CromEncoder, CromWeights, FrameKind};
use crate::field::{activate, dense_layers, init_layers, to_f32};
use crate::licrom::TrainingSet;
use crate::weights::Activation;
use crate::{Error, Result};
use burn::module::Module;
use burn::nn::Linear;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// Shape of the networks (`[network] kind = "crom"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CromConfig {
    /// r, the network's latent dimension (a `frame` adds its 3 or 6 ahead of these).
    pub latent: usize,
    /// Decoder hidden width and depth (CROM: 5 hidden layers).
    #[serde(default = "default_width")]
    pub width: usize,
    #[serde(default = "default_depth")]
    pub depth: usize,
    /// Encoder width (per-point layers and head).
    #[serde(default = "default_width")]
    pub encoder_width: usize,
    #[serde(default = "default_activation")]
    pub activation: Activation,
    /// Rigid motion kept out of the network. The trainer here sees only what it is given: the
    /// caller removes each frame's best-fit rigid motion from the snapshots first and records
    /// the frame in the model (`romflex::crom::frame`).
    #[serde(default)]
    pub frame: FrameKind,
}

fn default_width() -> usize {
    64
}
fn default_depth() -> usize {
    5
}
fn default_activation() -> Activation {
    Activation::Elu
}

impl CromConfig {
    pub fn validate(&self) -> Result<()> {
        if self.latent == 0 || self.width == 0 || self.depth == 0 || self.encoder_width == 0 {
            return Err(Error::Config(format!(
                "network.latent, width, depth and encoder_width must be positive (got {}, {}, {}, {})",
                self.latent, self.width, self.depth, self.encoder_width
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

/// Optimization settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CromSchedule {
    pub epochs: usize,
    /// Frames per minibatch.
    #[serde(default = "default_batch_frames")]
    pub batch_frames: usize,
    /// Points the encoder sees per frame (a fixed strided subset; all when larger).
    #[serde(default = "default_points")]
    pub encoder_points: usize,
    /// Points the decoder is scored at per frame and minibatch (fresh each time).
    #[serde(default = "default_points")]
    pub decoder_points: usize,
    #[serde(default = "default_lr")]
    pub learning_rate: f64,
    #[serde(default = "default_final_lr")]
    pub final_learning_rate: f64,
    /// Weight of the displacement-gradient term Σ w|∂g/∂X − ∂u/∂X|² / Σ w|∂u/∂X|² (0: values
    /// only). Elastic energy reads ∂u/∂X: a decoder fitted to values alone carries strain noise
    /// that multiplies the energy of its shapes, and the latent dynamics follow that energy.
    #[serde(default)]
    pub gradient_weight: f64,
    /// Where training runs: "cpu" (burn's flex backend, the default) or "wgpu" (a GPU; needs a
    /// build with the `train-wgpu` feature).
    #[serde(default)]
    pub device: crate::device::TrainDevice,
    #[serde(default)]
    pub seed: u64,
}

fn default_batch_frames() -> usize {
    8
}
fn default_points() -> usize {
    512
}
fn default_lr() -> f64 {
    1e-3
}
fn default_final_lr() -> f64 {
    5e-5
}

impl CromSchedule {
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.epochs == 0
            || self.batch_frames == 0
            || self.encoder_points == 0
            || self.decoder_points == 0
        {
            return bad(
                "schedule.epochs, batch_frames, encoder_points and decoder_points must be positive"
                    .into(),
            );
        }
        for (name, v) in [
            ("learning_rate", self.learning_rate),
            ("final_learning_rate", self.final_learning_rate),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("schedule.{name} must be positive, got {v}"));
            }
        }
        if !(self.gradient_weight.is_finite() && self.gradient_weight >= 0.0) {
            return bad(format!(
                "schedule.gradient_weight must be ≥ 0, got {}",
                self.gradient_weight
            ));
        }
        Ok(())
    }

    fn learning_rate_at(&self, step: usize, total: usize) -> f64 {
        let t = step as f64 / total.max(1) as f64;
        self.learning_rate * (self.final_learning_rate / self.learning_rate).powf(t)
    }
}

/// The trainable networks.
#[derive(Module, Debug)]
pub struct CromNet {
    pub decoder: Vec<Linear>,
    pub point_layers: Vec<Linear>,
    pub head_layers: Vec<Linear>,
}

/// One epoch's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CromEpoch {
    pub epoch: usize,
    /// Mean relative reconstruction loss of the epoch's minibatches.
    pub loss: f64,
    pub learning_rate: f64,
    pub seconds: f64,
}

#[derive(Debug, Clone, Default)]
pub struct CromCheckpoints {
    pub dir: Option<PathBuf>,
    /// Every this many epochs (0: only at the end).
    pub every: usize,
    pub resume: bool,
}

#[derive(Debug, Clone)]
pub struct TrainedCrom {
    pub weights: CromWeights,
    pub history: Vec<CromEpoch>,
    pub epochs_run: usize,
    pub seconds: f64,
    /// Decoder point evaluations per second of training (the throughput measure).
    pub samples_per_second: f64,
    /// The strided point subset the encoder reads (indices into the training set).
    pub encoder_subset: Vec<usize>,
}

#[derive(Debug, Serialize, Deserialize)]
struct CheckpointState {
    network: CromConfig,
    schedule: CromSchedule,
    center: [f64; 3],
    scale: f64,
    displacement_scale: f64,
    points: usize,
    frames: usize,
    history: Vec<CromEpoch>,
}

/// What is not trained.
struct Meta {
    latent: usize,
    activation: Activation,
    center: [f64; 3],
    scale: f64,
    displacement_scale: f64,
}

/// Evenly strided indices: `count` of `0..n` (all when count ≥ n).
pub fn strided_subset(n: usize, count: usize) -> Vec<usize> {
    if count >= n {
        return (0..n).collect();
    }
    (0..count).map(|i| i * n / count).collect()
}

fn mlp(
    layers: &[Linear],
    activation: Activation,
    mut h: Tensor<2>,
    activate_last: bool,
) -> Tensor<2> {
    let last = layers.len() - 1;
    for (l, layer) in layers.iter().enumerate() {
        let z = layer.forward(h);
        h = if l < last || activate_last {
            activate(activation, z)
        } else {
            z
        };
    }
    h
}

fn tensor2(values: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

/// Trains a CROM autoencoder on `set`. Deterministic for a given seed; epoch e draws its frame
/// order and decoder points from a generator seeded by (seed, e), so a resumed run replays the
/// same batches.
///
/// `gradients` (with `schedule.gradient_weight` > 0): per frame, the displacement gradient at
/// every point, 9 values ∂u_c/∂X_d at 3c + d.
pub fn train(
    set: &TrainingSet,
    gradients: Option<&[Vec<f64>]>,
    network: &CromConfig,
    schedule: &CromSchedule,
    checkpoints: &CromCheckpoints,
    mut on_epoch: impl FnMut(&CromEpoch),
) -> Result<TrainedCrom> {
    set.validate()?;
    network.validate()?;
    schedule.validate()?;
    let gradients = match (schedule.gradient_weight > 0.0, gradients) {
        (false, _) => None,
        (true, None) => {
            return Err(Error::Config(
                "schedule.gradient_weight > 0 needs the snapshots' displacement gradients".into(),
            ));
        }
        (true, Some(g)) => {
            let n = set.points.len();
            if g.len() != set.frames.len() || g.iter().any(|f| f.len() != 9 * n) {
                return Err(Error::Data(format!(
                    "need 9 gradient values per point ({n} points) for each of {} frames",
                    set.frames.len()
                )));
            }
            if g.iter().flatten().any(|v| !v.is_finite()) {
                return Err(Error::Data("a displacement gradient is not finite".into()));
            }
            Some(g)
        }
    };
    let device = schedule.device.autodiff()?;
    let (center, scale) = set.normalization();
    let displacement_scale = set
        .frames
        .iter()
        .flat_map(|u| {
            u.chunks(3)
                .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        })
        .fold(0.0f64, f64::max);
    let mut meta = Meta {
        latent: network.latent,
        activation: network.activation,
        center,
        scale,
        displacement_scale,
    };
    let (r, w, ew) = (network.latent, network.width, network.encoder_width);
    let mut sizes = vec![3 + r];
    sizes.extend(std::iter::repeat_n(w, network.depth));
    sizes.push(3);
    let mut net = CromNet {
        decoder: init_layers(&sizes, network.activation, schedule.seed, &device),
        point_layers: init_layers(&[6, ew, ew], network.activation, schedule.seed + 2, &device),
        head_layers: init_layers(&[ew, ew, r], network.activation, schedule.seed + 3, &device),
    };
    let mut optim = AdamConfig::new().init();
    let mut history = Vec::new();
    if checkpoints.resume {
        let dir = checkpoints
            .dir
            .as_ref()
            .ok_or_else(|| Error::Config("resume needs a checkpoint directory".into()))?;
        let state: CheckpointState = checkpoint::read_state(dir)?;
        if state.network != *network
            || state.schedule != *schedule
            || state.points != set.points.len()
            || state.frames != set.frames.len()
        {
            return Err(Error::Config(format!(
                "{}: the checkpoint was made with another network, schedule or dataset",
                dir.display()
            )));
        }
        (net, optim) = checkpoint::load(dir, net, optim)?;
        meta.center = state.center;
        meta.scale = state.scale;
        meta.displacement_scale = state.displacement_scale;
        history = state.history;
    }

    let n = set.points.len();
    let nf = set.frames.len();
    let bf = schedule.batch_frames.min(nf);
    let encoder_subset = strided_subset(n, schedule.encoder_points);
    let dp = schedule.decoder_points.min(n);
    let steps_per_epoch = nf.div_ceil(bf);
    let total_steps = steps_per_epoch * schedule.epochs;
    let start_epoch = history.len();
    let started = Instant::now();
    let mut samples = 0usize;
    for epoch in start_epoch..schedule.epochs {
        let t = Instant::now();
        let mut rng = StdRng::seed_from_u64(
            schedule.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let mut order: Vec<usize> = (0..nf).collect();
        order.shuffle(&mut rng);
        let mut loss_sum = 0.0;
        let mut lr = schedule.learning_rate;
        for (b, frames) in order.chunks(bf).enumerate() {
            lr = schedule.learning_rate_at(epoch * steps_per_epoch + b, total_steps);
            let points: Vec<Vec<usize>> = frames
                .iter()
                .map(|_| (0..dp).map(|_| rng.random_range(0..n)).collect())
                .collect();
            let batch = Batch {
                frames,
                encoder_subset: &encoder_subset,
                points: &points,
                gradients: gradients.map(|g| (g, schedule.gradient_weight)),
            };
            let loss = batch_loss(&net, &meta, set, &batch, &device)?;
            let value = to_f32(loss.clone().detach().into_data())?[0] as f64;
            if !value.is_finite() {
                return Err(Error::Diverged(format!(
                    "the loss became {value}; lower schedule.learning_rate"
                )));
            }
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(lr, net, grads);
            loss_sum += value;
            samples += frames.len() * dp;
        }
        history.push(CromEpoch {
            epoch,
            loss: loss_sum / steps_per_epoch as f64,
            learning_rate: lr,
            seconds: t.elapsed().as_secs_f64(),
        });
        let done = epoch + 1 == schedule.epochs;
        if let Some(dir) = &checkpoints.dir
            && (done || (checkpoints.every > 0 && (epoch + 1) % checkpoints.every == 0))
        {
            let state = CheckpointState {
                network: network.clone(),
                schedule: schedule.clone(),
                center: meta.center,
                scale: meta.scale,
                displacement_scale: meta.displacement_scale,
                points: n,
                frames: nf,
                history: history.clone(),
            };
            checkpoint::save(dir, &net, &optim, &state)?;
        }
        on_epoch(history.last().expect("an epoch was just recorded"));
    }
    let seconds = started.elapsed().as_secs_f64();
    let weights = CromWeights {
        latent: meta.latent,
        activation: meta.activation,
        center: meta.center,
        scale: meta.scale,
        displacement_scale: meta.displacement_scale,
        decoder: dense_layers(&net.decoder)?,
        encoder: Some(CromEncoder {
            point_layers: dense_layers(&net.point_layers)?,
            head_layers: dense_layers(&net.head_layers)?,
        }),
        frame: None,
    };
    weights.validate()?;
    Ok(TrainedCrom {
        weights,
        epochs_run: schedule.epochs - start_epoch,
        history,
        seconds,
        samples_per_second: if seconds > 0.0 {
            samples as f64 / seconds
        } else {
            0.0
        },
        encoder_subset,
    })
}

/// One minibatch: its frames, the encoder's points, each frame's decoder points, and the
/// gradient targets with their weight.
struct Batch<'a> {
    frames: &'a [usize],
    encoder_subset: &'a [usize],
    points: &'a [Vec<usize>],
    gradients: Option<(&'a [Vec<f64>], f64)>,
}

/// The batch's relative reconstruction loss (plus the weighted relative gradient loss): encode
/// each frame at the encoder subset, decode at its points.
fn batch_loss(
    net: &CromNet,
    meta: &Meta,
    set: &TrainingSet,
    batch: &Batch,
    device: &Device,
) -> Result<Tensor<1>> {
    let frames = batch.frames;
    let (b, pe, r) = (frames.len(), batch.encoder_subset.len(), meta.latent);
    let su = meta.displacement_scale;
    let xhat = |p: usize| -> [f32; 3] {
        let x = set.points[p];
        std::array::from_fn(|d| ((x[d] - meta.center[d]) * meta.scale) as f32)
    };
    let mut enc_in = Vec::with_capacity(b * pe * 6);
    for &f in frames {
        for &p in batch.encoder_subset {
            enc_in.extend(xhat(p));
            enc_in.extend((0..3).map(|c| (set.frames[f][3 * p + c] / su) as f32));
        }
    }
    let features = mlp(
        &net.point_layers,
        meta.activation,
        tensor2(enc_in, [b * pe, 6], device),
        true,
    );
    let width = features.dims()[1];
    let pooled: Tensor<2> = features
        .reshape([b, pe, width])
        .mean_dim(1)
        .reshape([b, width]);
    let q = mlp(&net.head_layers, meta.activation, pooled, false);
    let dp = batch.points[0].len();
    let rows = b * dp;
    let mut x_in = Vec::with_capacity(rows * 3);
    let mut target = Vec::with_capacity(rows * 3);
    let mut weight = Vec::with_capacity(rows);
    let mut size = 0.0;
    for (&f, pts) in frames.iter().zip(batch.points) {
        for &p in pts {
            x_in.extend(xhat(p));
            let u: [f64; 3] = std::array::from_fn(|c| set.frames[f][3 * p + c] / su);
            target.extend(u.map(|v| v as f32));
            weight.push(set.weights[p] as f32);
            size += set.weights[p] * u.iter().map(|v| v * v).sum::<f64>();
        }
    }
    let q_rows: Tensor<2> = q.reshape([b, 1, r]).repeat_dim(1, dp).reshape([rows, r]);
    let input = Tensor::cat(vec![tensor2(x_in, [rows, 3], device), q_rows], 1);
    let w = tensor2(weight.clone(), [rows, 1], device);
    let Some((gradients, lambda)) = batch.gradients else {
        let out = mlp(&net.decoder, meta.activation, input, false);
        let residual = out - tensor2(target, [rows, 3], device);
        return Ok((residual.square() * w)
            .sum()
            .div_scalar(size.max(f64::MIN_POSITIVE)));
    };
    // ∂g/∂X by forward-mode tangents along X_0, X_1, X_2 (∂x̂/∂X = scale; q held fixed).
    let mut seed = vec![0f32; 3 * rows * (3 + r)];
    for d in 0..3 {
        for i in 0..rows {
            seed[(d * rows + i) * (3 + r) + d] = meta.scale as f32;
        }
    }
    let (out, tangents) = crate::field::forward_tangents(
        &net.decoder,
        meta.activation,
        input,
        tensor2(seed, [3 * rows, 3 + r], device),
    );
    // Row d·rows + i, column c: ∂u_c/∂X_d / s_u at decoder point i.
    let mut grad_target = vec![0f32; 3 * rows * 3];
    let mut grad_size = 0.0;
    let mut i = 0;
    for (&f, pts) in frames.iter().zip(batch.points) {
        for &p in pts {
            for d in 0..3 {
                for c in 0..3 {
                    let v = gradients[f][9 * p + 3 * c + d] / su;
                    grad_target[(d * rows + i) * 3 + c] = v as f32;
                    grad_size += set.weights[p] * v * v;
                }
            }
            i += 1;
        }
    }
    let residual = out - tensor2(target, [rows, 3], device);
    let values = (residual.square() * w.clone())
        .sum()
        .div_scalar(size.max(f64::MIN_POSITIVE));
    let w3 = tensor2(
        (0..3).flat_map(|_| weight.iter().copied()).collect(),
        [3 * rows, 1],
        device,
    );
    let grad_residual = tangents - tensor2(grad_target, [3 * rows, 3], device);
    let grads = (grad_residual.square() * w3)
        .sum()
        .div_scalar(grad_size.max(f64::MIN_POSITIVE));
    Ok(values + grads.mul_scalar(lambda))
}
