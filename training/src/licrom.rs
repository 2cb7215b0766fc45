//! LiCROM training: learn g so that every snapshot u_f is well represented in span{g_i}.
//!
//! Latent codes come from a *differentiable least-squares projection* rather than an encoder:
//! per minibatch, q = argmin_q ‖u − G q‖²_W + ε‖q‖² with G = g(points) and W the points' masses.
//! At that minimizer ∂/∂q of the objective vanishes, so the gradient of the projected loss with
//! respect to the network equals the gradient of ‖u − G q*‖²_W with q* held fixed (variable
//! projection / envelope theorem). q* is therefore solved outside the graph, in f64 (k × k
//! Cholesky), and no differentiable linear solve is needed. The loss is relative,
//! Σ‖u − Gq*‖²_W / Σ‖u‖²_W, and invariant to the scale of g; an encoder would add parameters and
//! never beat the exact projection that the reduced simulator itself uses.

use crate::checkpoint;
use crate::field::{FieldConfig, FieldNet, NeuralField, to_f32};
use crate::weights::FieldWeights;
use crate::{Error, Result};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// What the trainer learns from: point samples (rest positions), their weights (masses) and
/// snapshot displacements, frame-major (`frames[f][3p + c]`). Nothing here knows about meshes.
#[derive(Debug, Clone)]
pub struct TrainingSet {
    pub points: Vec<[f64; 3]>,
    pub weights: Vec<f64>,
    pub frames: Vec<Vec<f64>>,
}

impl TrainingSet {
    /// Shapes agree, values are finite, weights positive, and some frame moves.
    pub fn validate(&self) -> Result<()> {
        let n = self.points.len();
        let bad = |m: String| Err(Error::Data(m));
        if n == 0 {
            return bad("no points".into());
        }
        if self.frames.is_empty() {
            return bad("no snapshot frames".into());
        }
        if self.weights.len() != n {
            return bad(format!("{} weights for {n} points", self.weights.len()));
        }
        if let Some(p) = self
            .points
            .iter()
            .position(|x| x.iter().any(|v| !v.is_finite()))
        {
            return bad(format!("point {p} is not finite"));
        }
        if let Some(p) = self
            .weights
            .iter()
            .position(|w| !(w.is_finite() && *w > 0.0))
        {
            return bad(format!(
                "weight {p} is {} (must be positive)",
                self.weights[p]
            ));
        }
        for (f, u) in self.frames.iter().enumerate() {
            if u.len() != 3 * n {
                return bad(format!(
                    "frame {f} has {} values, {n} points need {}",
                    u.len(),
                    3 * n
                ));
            }
            if let Some(i) = u.iter().position(|v| !v.is_finite()) {
                return bad(format!("frame {f}, value {i} is not finite"));
            }
        }
        if self.frames.iter().all(|u| u.iter().all(|&v| v == 0.0)) {
            return bad("every frame is zero: nothing to learn".into());
        }
        Ok(())
    }

    /// Center and scale mapping the points' bounding box to [−1, 1] along its longest side.
    pub fn normalization(&self) -> ([f64; 3], f64) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for x in &self.points {
            for d in 0..3 {
                lo[d] = lo[d].min(x[d]);
                hi[d] = hi[d].max(x[d]);
            }
        }
        let extent = (0..3).map(|d| hi[d] - lo[d]).fold(0.0, f64::max);
        let center = [0, 1, 2].map(|d| 0.5 * (lo[d] + hi[d]));
        (center, if extent > 0.0 { 2.0 / extent } else { 1.0 })
    }
}

/// Optimization settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schedule {
    pub epochs: usize,
    /// Points per minibatch (all points when larger).
    #[serde(default = "default_batch_points")]
    pub batch_points: usize,
    /// Frames per minibatch (all frames when larger).
    #[serde(default = "default_batch_frames")]
    pub batch_frames: usize,
    /// Adam learning rate at the start, decayed exponentially to `final_learning_rate`.
    #[serde(default = "default_lr")]
    pub learning_rate: f64,
    #[serde(default = "default_final_lr")]
    pub final_learning_rate: f64,
    /// Weight of the scale-free smoothness term Σ‖∂g/∂X‖² / Σ‖g‖² (0: reconstruction only).
    #[serde(default)]
    pub smoothness: f64,
    /// Ridge of the projection relative to the mean diagonal of GᵀWG.
    #[serde(default = "default_ridge")]
    pub ridge: f64,
    /// Where training runs: "cpu" (burn's flex backend, the default) or "wgpu" (a GPU; needs a
    /// build with the `train-wgpu` feature).
    #[serde(default)]
    pub device: crate::device::TrainDevice,
    #[serde(default)]
    pub seed: u64,
}

fn default_batch_points() -> usize {
    2048
}
fn default_batch_frames() -> usize {
    32
}
fn default_lr() -> f64 {
    1e-3
}
fn default_final_lr() -> f64 {
    1e-4
}
fn default_ridge() -> f64 {
    1e-6
}

impl Schedule {
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.epochs == 0 || self.batch_points == 0 || self.batch_frames == 0 {
            return bad("schedule.epochs, batch_points and batch_frames must be positive".into());
        }
        for (name, v) in [
            ("learning_rate", self.learning_rate),
            ("final_learning_rate", self.final_learning_rate),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("schedule.{name} must be positive, got {v}"));
            }
        }
        if !(self.smoothness.is_finite() && self.smoothness >= 0.0) {
            return bad(format!(
                "schedule.smoothness must be ≥ 0, got {}",
                self.smoothness
            ));
        }
        if !(self.ridge.is_finite() && self.ridge >= 0.0) {
            return bad(format!("schedule.ridge must be ≥ 0, got {}", self.ridge));
        }
        Ok(())
    }

    /// Learning rate after `step` of `total` steps (exponential interpolation).
    fn learning_rate_at(&self, step: usize, total: usize) -> f64 {
        let t = step as f64 / total.max(1) as f64;
        self.learning_rate * (self.final_learning_rate / self.learning_rate).powf(t)
    }
}

/// Where and how often to checkpoint; `resume` continues from the checkpoint in `dir`.
#[derive(Debug, Clone, Default)]
pub struct Checkpoints {
    pub dir: Option<PathBuf>,
    /// Every this many epochs (0: only at the end).
    pub every: usize,
    pub resume: bool,
}

/// One epoch's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochLoss {
    pub epoch: usize,
    /// Mean relative reconstruction loss of the epoch's minibatches.
    pub loss: f64,
    pub learning_rate: f64,
    pub seconds: f64,
}

/// Reported after every epoch.
pub struct Progress<'a> {
    pub epoch: usize,
    pub epochs: usize,
    pub last: &'a EpochLoss,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct Trained {
    pub weights: FieldWeights,
    pub history: Vec<EpochLoss>,
    /// Epochs run by this call (a resumed run counts only its own).
    pub epochs_run: usize,
    pub seconds: f64,
    /// Point-frame pairs reconstructed per second of training (the throughput measure).
    pub samples_per_second: f64,
}

/// What a checkpoint stores next to the module and optimizer records.
#[derive(Debug, Serialize, Deserialize)]
struct CheckpointState {
    field: FieldConfig,
    schedule: Schedule,
    center: [f64; 3],
    scale: f64,
    points: usize,
    frames: usize,
    history: Vec<EpochLoss>,
}

/// Trains a field on `set`. Deterministic for a given seed: the field draws its initial
/// parameters from its own generator, and epoch e
/// shuffles with a generator seeded by (seed, e), so a resumed run replays the same batches.
pub fn train(
    set: &TrainingSet,
    field: &FieldConfig,
    schedule: &Schedule,
    checkpoints: &Checkpoints,
    mut on_epoch: impl FnMut(&Progress),
) -> Result<Trained> {
    set.validate()?;
    field.validate()?;
    schedule.validate()?;
    let device = schedule.device.autodiff()?;
    let (center, scale) = set.normalization();
    let mut model = NeuralField::new(field, center, scale, schedule.seed, &device);
    let mut optim = AdamConfig::new().init();
    let mut history = Vec::new();

    if checkpoints.resume {
        let dir = checkpoints
            .dir
            .as_ref()
            .ok_or_else(|| Error::Config("resume needs a checkpoint directory".into()))?;
        let state: CheckpointState = checkpoint::read_state(dir)?;
        if state.field != *field
            || state.schedule != *schedule
            || state.points != set.points.len()
            || state.frames != set.frames.len()
        {
            return Err(Error::Config(format!(
                "{}: the checkpoint was made with another network, schedule or dataset",
                dir.display()
            )));
        }
        (model.net, optim) = checkpoint::load(dir, model.net, optim)?;
        model.center = state.center;
        model.scale = state.scale;
        history = state.history;
    }

    let n = set.points.len();
    let nf = set.frames.len();
    let bp = schedule.batch_points.min(n);
    let bf = schedule.batch_frames.min(nf);
    let point_batches = n.div_ceil(bp);
    let frame_batches = nf.div_ceil(bf);
    let steps_per_epoch = point_batches * frame_batches;
    let total_steps = steps_per_epoch * schedule.epochs;
    let start_epoch = history.len();
    let started = Instant::now();
    let mut samples = 0usize;

    for epoch in start_epoch..schedule.epochs {
        let t = Instant::now();
        let mut rng = StdRng::seed_from_u64(
            schedule.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let mut point_order: Vec<usize> = (0..n).collect();
        let mut frame_order: Vec<usize> = (0..nf).collect();
        point_order.shuffle(&mut rng);
        frame_order.shuffle(&mut rng);
        let mut loss_sum = 0.0;
        let mut lr = schedule.learning_rate;
        for (b, (points, frames)) in point_order
            .chunks(bp)
            .flat_map(|p| frame_order.chunks(bf).map(move |f| (p, f)))
            .enumerate()
        {
            lr = schedule.learning_rate_at(epoch * steps_per_epoch + b, total_steps);
            let (loss, net) = step(
                &model, set, points, frames, schedule, &mut optim, lr, &device,
            )?;
            model.net = net;
            loss_sum += loss;
            samples += points.len() * frames.len();
        }
        history.push(EpochLoss {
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
                field: field.clone(),
                schedule: schedule.clone(),
                center: model.center,
                scale: model.scale,
                points: set.points.len(),
                frames: set.frames.len(),
                history: history.clone(),
            };
            checkpoint::save(dir, &model.net, &optim, &state)?;
        }
        on_epoch(&Progress {
            epoch,
            epochs: schedule.epochs,
            last: history.last().expect("an epoch was just recorded"),
        });
    }
    let seconds = started.elapsed().as_secs_f64();
    Ok(Trained {
        weights: model.to_weights()?,
        epochs_run: schedule.epochs - start_epoch,
        history,
        seconds,
        samples_per_second: if seconds > 0.0 {
            samples as f64 / seconds
        } else {
            0.0
        },
    })
}

/// One minibatch: project, take the loss, step Adam. Returns the batch loss and updated net.
#[allow(clippy::too_many_arguments)]
fn step(
    model: &NeuralField,
    set: &TrainingSet,
    points: &[usize],
    frames: &[usize],
    schedule: &Schedule,
    optim: &mut ModuleOptimizer,
    lr: f64,
    device: &Device,
) -> Result<(f64, FieldNet)> {
    let p = points.len();
    let f = frames.len();
    let k = model.k;
    let xs: Vec<[f64; 3]> = points.iter().map(|&i| set.points[i]).collect();
    let x = model.normalize(&xs, device);
    // Row 3p + c of U is displacement component c of point p; rows carry the point's weight.
    let mut u = vec![0f64; 3 * p * f];
    let mut row_weight = vec![0f64; 3 * p];
    for (a, &i) in points.iter().enumerate() {
        for c in 0..3 {
            row_weight[3 * a + c] = set.weights[i];
            for (b, &fr) in frames.iter().enumerate() {
                u[(3 * a + c) * f + b] = set.frames[fr][3 * i + c];
            }
        }
    }
    let (g, jac) = if schedule.smoothness > 0.0 {
        let (g, j) = model.forward_with_jacobian(x);
        (g, Some(j))
    } else {
        (model.forward(x), None)
    };
    // [P, 3k] → [3P, k]: row 3p + c, column i.
    let g_rows = g.clone().reshape([3 * p, k]);
    let g_values = to_f32(g_rows.clone().detach().into_data())?;
    let q = project(&g_values, &u, &row_weight, k, f, schedule.ridge);

    let q_t: Tensor<2> = Tensor::from_data(
        TensorData::new(q.iter().map(|&v| v as f32).collect::<Vec<_>>(), [k, f]),
        device,
    );
    let u_t: Tensor<2> = Tensor::from_data(
        TensorData::new(u.iter().map(|&v| v as f32).collect::<Vec<_>>(), [3 * p, f]),
        device,
    );
    let w_t: Tensor<2> = Tensor::from_data(
        TensorData::new(
            row_weight.iter().map(|&v| v as f32).collect::<Vec<_>>(),
            [3 * p, 1],
        ),
        device,
    );
    let size: f64 = u
        .chunks(f)
        .zip(&row_weight)
        .map(|(row, w)| w * row.iter().map(|v| v * v).sum::<f64>())
        .sum();
    let size = size.max(f64::MIN_POSITIVE);
    let residual = u_t - g_rows.matmul(q_t);
    let mut loss = (residual.square() * w_t).sum().div_scalar(size);
    let reconstruction = to_f32(loss.clone().detach().into_data())?[0] as f64;
    if let Some(j) = jac {
        let num = j.square().sum();
        let den = g.square().sum().add_scalar(1e-12);
        loss = loss + (num / den).mul_scalar(schedule.smoothness);
    }
    if !reconstruction.is_finite() {
        return Err(Error::Diverged(format!(
            "the loss became {reconstruction}; lower schedule.learning_rate"
        )));
    }
    let grads = GradientsParams::from_grads(loss.backward(), &model.net);
    let net = optim.step(lr, model.net.clone(), grads);
    Ok((reconstruction, net))
}

/// q = (GᵀWG + εI)⁻¹ GᵀWU in f64, with G `rows × k` (f32, row-major) and U `rows × f`.
fn project(g: &[f32], u: &[f64], w: &[f64], k: usize, f: usize, ridge: f64) -> Vec<f64> {
    let rows = w.len();
    let mut a = nalgebra::DMatrix::<f64>::zeros(k, k);
    let mut rhs = nalgebra::DMatrix::<f64>::zeros(k, f);
    for r in 0..rows {
        let gr = &g[r * k..(r + 1) * k];
        let ur = &u[r * f..(r + 1) * f];
        for i in 0..k {
            let wgi = w[r] * gr[i] as f64;
            for j in 0..k {
                a[(i, j)] += wgi * gr[j] as f64;
            }
            for b in 0..f {
                rhs[(i, b)] += wgi * ur[b];
            }
        }
    }
    let mean_diag = a.trace() / k as f64;
    let eps = (ridge * mean_diag).max(f64::MIN_POSITIVE);
    for i in 0..k {
        a[(i, i)] += eps;
    }
    // GᵀWG + εI is SPD with ε > 0; should rounding still break Cholesky, a pseudo-inverse
    // solve keeps the projection defined.
    let q = match a.clone().cholesky() {
        Some(ch) => ch.solve(&rhs),
        None => a
            .svd(true, true)
            .solve(&rhs, 1e-12 * mean_diag)
            .unwrap_or_else(|_| nalgebra::DMatrix::zeros(k, f)),
    };
    // Row-major k × f.
    let mut out = vec![0.0; k * f];
    for i in 0..k {
        for b in 0..f {
            out[i * f + b] = q[(i, b)];
        }
    }
    out
}
