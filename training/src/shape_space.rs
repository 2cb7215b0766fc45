//! Shape-space eigenfunctions (after "Shape Space Spectra", SIGGRAPH 2025): one network
//! φ(X, β) whose m output functions are the low eigenfunctions of every shape of a family.
//!
//! Per minibatch a few shapes β are drawn with fresh Monte-Carlo points inside each (the
//! caller's [`ShapeSampler`]: the crate knows no geometry). For each shape:
//! - the functions and their physical-space gradients come from one forward pass with
//!   forward-mode tangents ([`forward_tangents`]; burn has no double backward, and the loss
//!   needs ∇_X φ);
//! - the mass and stiffness Gram matrices G_M = ΦᵀWΦ, G_K = ∇ΦᵀW_c∇Φ are formed;
//! - the functions are Gram–Schmidt orthogonalized in the mass inner product in the order of
//!   their Rayleigh quotients, chosen anew for this shape (greedy: next is the function with the
//!   least quotient once the earlier ones are projected out), so eigenvalue crossings between
//!   shapes only reorder the functions;
//! - each orthogonalized function's Rayleigh quotient ρ_t enters the loss, with the earlier
//!   functions detached: ρ_t trains function t only (causal gradient filtering), so a higher
//!   function cannot pull a lower one off its eigenspace.
//!
//! The orthogonalization runs on the m × m Gram matrices, not on the points: ψ_t = φ_{o_t} −
//! Σ_{s<t} a_ts ψ_s with ψ_s = Φ c_s detached, so ‖ψ_t‖²_M = G_M[o_t,o_t] − Σ a_ts² and
//! ‖∇ψ_t‖² = G_K[o_t,o_t] − 2Σ a_ts b_ts + Σ a_ts a_ts' (CᵀG_KC)_ss', with a = (ΦᵀWΦ_d C)[o_t],
//! b = (∇ΦᵀW_c∇Φ_d C)[o_t]. The loss is Σ_t log ρ_t: its gradient ∇ρ_t/ρ_t weighs all modes
//! alike, where Σ ρ_t would let the highest dominate.

use crate::checkpoint;
use crate::field::{FieldNet, dense_layers, forward_tangents, init_layers, to_f32};
use crate::shape_weights::{Objective, ShapeFieldWeights};
use crate::weights::Activation;
use crate::{Error, Result};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// Shape of the network (`[network] kind = "shape_space"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeNetConfig {
    /// m, the constant function included.
    pub functions: usize,
    #[serde(default = "default_width")]
    pub width: usize,
    #[serde(default = "default_depth")]
    pub depth: usize,
    #[serde(default = "default_activation")]
    pub activation: Activation,
    /// F Gaussian Fourier frequencies of x̂ (2F features).
    #[serde(default = "default_features")]
    pub fourier_features: usize,
    /// Standard deviation of the frequencies (feature sin(π b·x̂), x̂ ∈ [−1, 1]).
    #[serde(default = "default_fourier_scale")]
    pub fourier_scale: f64,
    #[serde(default = "default_objective")]
    pub objective: Objective,
}

fn default_width() -> usize {
    64
}
fn default_depth() -> usize {
    4
}
fn default_activation() -> Activation {
    Activation::Elu
}
fn default_features() -> usize {
    16
}
fn default_fourier_scale() -> f64 {
    1.0
}
fn default_objective() -> Objective {
    Objective::Laplace
}

impl ShapeNetConfig {
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.functions < 2 {
            return bad(format!(
                "network.functions must be ≥ 2 (the constant and one learned), got {}",
                self.functions
            ));
        }
        if self.width == 0 || self.depth == 0 {
            return bad("network.width and network.depth must be positive".into());
        }
        if !(self.fourier_scale.is_finite() && self.fourier_scale > 0.0) {
            return bad(format!(
                "network.fourier_scale must be positive, got {}",
                self.fourier_scale
            ));
        }
        if let Activation::Siren { omega0 } = self.activation
            && !(omega0.is_finite() && omega0 > 0.0)
        {
            return bad(format!(
                "network.activation.omega0 must be positive, got {omega0}"
            ));
        }
        Ok(())
    }
}

/// Optimization settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeSchedule {
    /// Adam steps (one minibatch of shapes each).
    pub steps: usize,
    #[serde(default = "default_shapes")]
    pub shapes_per_batch: usize,
    #[serde(default = "default_points")]
    pub points_per_shape: usize,
    /// Adam learning rate, decayed exponentially to `final_learning_rate`.
    #[serde(default = "default_lr")]
    pub learning_rate: f64,
    #[serde(default = "default_final_lr")]
    pub final_learning_rate: f64,
    /// One history record per this many steps (their mean loss).
    #[serde(default = "default_record")]
    pub record_every: usize,
    /// Where training runs: "cpu" (burn's flex backend, the default) or "wgpu" (a GPU; needs a
    /// build with the `train-wgpu` feature).
    #[serde(default)]
    pub device: crate::device::TrainDevice,
    #[serde(default)]
    pub seed: u64,
}

fn default_shapes() -> usize {
    4
}
fn default_points() -> usize {
    1024
}
fn default_lr() -> f64 {
    1e-3
}
fn default_final_lr() -> f64 {
    5e-5
}
fn default_record() -> usize {
    10
}

impl ShapeSchedule {
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.steps == 0 || self.shapes_per_batch == 0 || self.record_every == 0 {
            return bad(
                "schedule.steps, shapes_per_batch and record_every must be positive".into(),
            );
        }
        if self.points_per_shape < 8 {
            return bad(format!(
                "schedule.points_per_shape must be ≥ 8, got {}",
                self.points_per_shape
            ));
        }
        for (name, v) in [
            ("learning_rate", self.learning_rate),
            ("final_learning_rate", self.final_learning_rate),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("schedule.{name} must be positive, got {v}"));
            }
        }
        Ok(())
    }

    fn learning_rate_at(&self, step: usize) -> f64 {
        let t = step as f64 / self.steps.max(1) as f64;
        self.learning_rate * (self.final_learning_rate / self.learning_rate).powf(t)
    }
}

/// What the network's inputs are normalized by, and the family it describes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeDomain {
    /// x̂ = (X − center)·scale.
    pub center: [f64; 3],
    pub scale: f64,
    pub beta_lo: Vec<f64>,
    pub beta_hi: Vec<f64>,
    /// The family, as the caller describes it; stored in the model file.
    pub family: serde_json::Value,
}

/// One shape's Monte-Carlo cubature: points inside it with their mass weights (volume × ρ per
/// point) and stiffness weights (volume × the operator's coefficient: 1 for Laplace, 4μ + λ
/// for the elastic objective).
#[derive(Debug, Clone)]
pub struct ShapeSample {
    pub beta: Vec<f64>,
    pub points: Vec<[f64; 3]>,
    pub mass: Vec<f64>,
    pub stiffness: Vec<f64>,
}

/// Draws the shapes and points of training step `step`; must be deterministic in its
/// arguments, so that a resumed run sees the same batches.
pub trait ShapeSampler {
    fn sample(&self, step: usize, shapes: usize, points: usize) -> Result<Vec<ShapeSample>>;
}

/// One history record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeRecord {
    /// The last step of the record (steps are counted from 0).
    pub step: usize,
    /// Mean over the record's steps of the batch-mean Σ_t log ρ_t.
    pub loss: f64,
    /// The Rayleigh quotients of the record's last batch, averaged over its shapes, in the
    /// order of each shape's orthogonalization (the constant's 0 first).
    pub rayleigh: Vec<f64>,
    pub learning_rate: f64,
    /// Seconds of training in this record.
    pub seconds: f64,
}

/// Checkpoint directory, period (in records) and whether to resume from it.
#[derive(Debug, Clone, Default)]
pub struct ShapeCheckpoints {
    pub dir: Option<PathBuf>,
    pub every: usize,
    pub resume: bool,
}

#[derive(Debug, Clone)]
pub struct TrainedShape {
    pub weights: ShapeFieldWeights,
    pub history: Vec<ShapeRecord>,
    /// Steps run by this call (a resumed run counts only its own).
    pub steps_run: usize,
    pub seconds: f64,
    /// Point evaluations (value and three tangents) per second of training.
    pub samples_per_second: f64,
}

#[derive(Debug, Serialize, Deserialize)]
struct CheckpointState {
    network: ShapeNetConfig,
    schedule: ShapeSchedule,
    domain: ShapeDomain,
    history: Vec<ShapeRecord>,
}

/// The network and what is not trained.
struct ShapeModel {
    net: FieldNet,
    meta: ShapeFieldWeights,
}

/// The Gaussian Fourier frequencies, drawn from a generator of their own (seed + 1, so that
/// they do not repeat the layers' draws): Box–Muller on uniform draws.
fn frequencies(count: usize, sigma: f64, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = StdRng::seed_from_u64(seed.wrapping_add(1));
    let mut normal = || {
        let u: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
        let v: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    };
    (0..count)
        .map(|_| [0; 3].map(|_| sigma * normal()))
        .collect()
}

impl ShapeModel {
    fn new(config: &ShapeNetConfig, domain: &ShapeDomain, seed: u64, device: &Device) -> Self {
        let meta = ShapeFieldWeights {
            functions: config.functions,
            objective: config.objective,
            activation: config.activation,
            center: domain.center,
            scale: domain.scale,
            beta_lo: domain.beta_lo.clone(),
            beta_hi: domain.beta_hi.clone(),
            frequencies: frequencies(config.fourier_features, config.fourier_scale, seed),
            layers: Vec::new(),
            family: domain.family.clone(),
        };
        let mut sizes = vec![meta.input_dim()];
        sizes.extend(std::iter::repeat_n(config.width, config.depth));
        sizes.push(config.functions - 1);
        let net = FieldNet {
            layers: init_layers(&sizes, config.activation, seed, device),
        };
        ShapeModel { net, meta }
    }

    fn to_weights(&self) -> Result<ShapeFieldWeights> {
        let mut w = self.meta.clone();
        w.layers = dense_layers(&self.net.layers)?;
        w.validate()?;
        Ok(w)
    }
}

/// Trains a shape-space field. Deterministic for a given seed and sampler.
pub fn train(
    domain: &ShapeDomain,
    sampler: &dyn ShapeSampler,
    config: &ShapeNetConfig,
    schedule: &ShapeSchedule,
    checkpoints: &ShapeCheckpoints,
    mut on_record: impl FnMut(&ShapeRecord, usize),
) -> Result<TrainedShape> {
    config.validate()?;
    schedule.validate()?;
    if domain.beta_lo.len() != domain.beta_hi.len()
        || !domain.scale.is_finite()
        || domain.scale <= 0.0
    {
        return Err(Error::Config("the shape domain is malformed".into()));
    }
    let device = schedule.device.autodiff()?;
    let mut model = ShapeModel::new(config, domain, schedule.seed, &device);
    let mut optim = AdamConfig::new().init();
    let mut history: Vec<ShapeRecord> = Vec::new();
    if checkpoints.resume {
        let dir = checkpoints
            .dir
            .as_ref()
            .ok_or_else(|| Error::Config("resume needs a checkpoint directory".into()))?;
        let state: CheckpointState = checkpoint::read_state(dir)?;
        if state.network != *config || state.schedule != *schedule || state.domain != *domain {
            return Err(Error::Config(format!(
                "{}: the checkpoint was made with another network, schedule or shape family",
                dir.display()
            )));
        }
        (model.net, optim) = checkpoint::load(dir, model.net, optim)?;
        history = state.history;
    }
    let start = history.last().map_or(0, |r| r.step + 1);
    let started = Instant::now();
    let mut samples = 0usize;
    let mut window = (0.0, 0usize, Instant::now());
    for step in start..schedule.steps {
        let shapes = sampler.sample(step, schedule.shapes_per_batch, schedule.points_per_shape)?;
        check_samples(&shapes, &model.meta)?;
        let lr = schedule.learning_rate_at(step);
        let (loss, rayleigh, net) = train_step(&model, &shapes, &mut optim, lr, &device)?;
        model.net = net;
        samples += shapes.iter().map(|s| s.points.len()).sum::<usize>();
        window.0 += loss;
        window.1 += 1;
        let done = step + 1 == schedule.steps;
        if (step + 1) % schedule.record_every == 0 || done {
            history.push(ShapeRecord {
                step,
                loss: window.0 / window.1 as f64,
                rayleigh,
                learning_rate: lr,
                seconds: window.2.elapsed().as_secs_f64(),
            });
            window = (0.0, 0, Instant::now());
            let records = history.len();
            if let Some(dir) = &checkpoints.dir
                && (done || (checkpoints.every > 0 && records.is_multiple_of(checkpoints.every)))
            {
                let state = CheckpointState {
                    network: config.clone(),
                    schedule: schedule.clone(),
                    domain: domain.clone(),
                    history: history.clone(),
                };
                checkpoint::save(dir, &model.net, &optim, &state)?;
            }
            on_record(history.last().expect("just recorded"), schedule.steps);
        }
    }
    let seconds = started.elapsed().as_secs_f64();
    Ok(TrainedShape {
        weights: model.to_weights()?,
        steps_run: schedule.steps.saturating_sub(start),
        history,
        seconds,
        samples_per_second: if seconds > 0.0 {
            samples as f64 / seconds
        } else {
            0.0
        },
    })
}

fn check_samples(shapes: &[ShapeSample], meta: &ShapeFieldWeights) -> Result<()> {
    for (b, s) in shapes.iter().enumerate() {
        let n = s.points.len();
        if n < 2 || s.mass.len() != n || s.stiffness.len() != n {
            return Err(Error::Data(format!(
                "shape {b}: {n} points with {} mass and {} stiffness weights",
                s.mass.len(),
                s.stiffness.len()
            )));
        }
        meta.check_beta(&s.beta)
            .map_err(|e| Error::Data(format!("shape {b}: {e}")))?;
        if s.points.iter().flatten().any(|v| !v.is_finite())
            || s.mass
                .iter()
                .chain(&s.stiffness)
                .any(|w| !(w.is_finite() && *w > 0.0))
        {
            return Err(Error::Data(format!(
                "shape {b}: points must be finite and weights positive"
            )));
        }
    }
    Ok(())
}

/// The network inputs of all shapes' points (`[R, in]`) and their tangents along X_0, X_1, X_2
/// (`[3R, in]`, direction-major), from the plain-number feature map the evaluator also uses.
fn inputs(meta: &ShapeFieldWeights, shapes: &[ShapeSample]) -> (Vec<f32>, Vec<f32>, usize) {
    let width = meta.input_dim();
    let rows: usize = shapes.iter().map(|s| s.points.len()).sum();
    let mut x = vec![0f32; rows * width];
    let mut t = vec![0f32; 3 * rows * width];
    let mut row = vec![0.0; width];
    let mut tangent = vec![0.0; 3 * width];
    let mut r = 0;
    for s in shapes {
        let beta_hat = meta.normalize_beta(&s.beta);
        for &p in &s.points {
            meta.features(p, &beta_hat, &mut row);
            meta.feature_tangents(&row, &mut tangent);
            for j in 0..width {
                x[r * width + j] = row[j] as f32;
                for d in 0..3 {
                    t[(d * rows + r) * width + j] = tangent[d * width + j] as f32;
                }
            }
            r += 1;
        }
    }
    (x, t, rows)
}

/// The order and M-orthonormal coefficients of Gram–Schmidt on m functions with mass and
/// stiffness Gram matrices `gm`, `gk` (row-major m × m): function 0 (the constant) first, then
/// greedily the function of least Rayleigh quotient once the chosen ones are projected out.
/// Returns the order and C (row-major m × m), column t the coefficients of ψ_t.
pub fn ordered_gram_schmidt(gm: &[f64], gk: &[f64], m: usize) -> (Vec<usize>, Vec<f64>) {
    let quad = |g: &[f64], v: &[f64]| -> f64 {
        let mut s = 0.0;
        for i in 0..m {
            for j in 0..m {
                s += v[i] * g[i * m + j] * v[j];
            }
        }
        s
    };
    let mut order = Vec::with_capacity(m);
    let mut columns: Vec<Vec<f64>> = Vec::with_capacity(m);
    let mut left: Vec<usize> = (0..m).collect();
    let scale = (0..m).map(|i| gm[i * m + i]).fold(0.0, f64::max);
    while !left.is_empty() {
        let mut best: Option<(f64, usize, Vec<f64>, f64)> = None;
        for (slot, &i) in left.iter().enumerate() {
            // The constant goes first, whatever its (zero) quotient's rounding.
            if order.is_empty() && i != 0 {
                continue;
            }
            let mut v = vec![0.0; m];
            v[i] = 1.0;
            for c in &columns {
                let proj: f64 = (0..m).map(|j| gm[i * m + j] * c[j]).sum();
                for j in 0..m {
                    v[j] -= proj * c[j];
                }
            }
            let norm = quad(gm, &v);
            // A function (nearly) inside the span of the chosen ones goes last.
            let rq = if norm > 1e-12 * scale {
                quad(gk, &v) / norm
            } else {
                f64::INFINITY
            };
            if best.as_ref().is_none_or(|b| rq < b.0) {
                best = Some((rq, slot, v, norm));
            }
        }
        let (_, slot, mut v, norm) = best.expect("a function is left");
        let s = 1.0 / norm.max(f64::MIN_POSITIVE).sqrt();
        v.iter_mut().for_each(|x| *x *= s);
        order.push(left.remove(slot));
        columns.push(v);
    }
    let mut c = vec![0.0; m * m];
    for (t, col) in columns.iter().enumerate() {
        for i in 0..m {
            c[i * m + t] = col[i];
        }
    }
    (order, c)
}

fn tensor2(values: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

/// The loss of one batch (Σ_t log ρ_t averaged over its shapes), the mean quotients by
/// position, and the network after one Adam step.
fn train_step(
    model: &ShapeModel,
    shapes: &[ShapeSample],
    optim: &mut ModuleOptimizer,
    lr: f64,
    device: &Device,
) -> Result<(f64, Vec<f64>, FieldNet)> {
    let (loss, rayleigh) = batch_loss(model, shapes, device)?;
    let value = to_f32(loss.clone().detach().into_data())?[0] as f64;
    if !value.is_finite() {
        return Err(Error::Diverged(format!(
            "the loss became {value}; lower schedule.learning_rate"
        )));
    }
    let grads = GradientsParams::from_grads(loss.backward(), &model.net);
    let net = optim.step(lr, model.net.clone(), grads);
    Ok((value, rayleigh, net))
}

fn batch_loss(
    model: &ShapeModel,
    shapes: &[ShapeSample],
    device: &Device,
) -> Result<(Tensor<1>, Vec<f64>)> {
    let meta = &model.meta;
    let m = meta.functions;
    let width = meta.input_dim();
    let (x, t, rows) = inputs(meta, shapes);
    let (h, g) = forward_tangents(
        &model.net.layers,
        meta.activation,
        tensor2(x, [rows, width], device),
        tensor2(t, [3 * rows, width], device),
    );
    // Strictly lower-triangular mask: ψ_t is orthogonalized against ψ_s, s < t.
    let lower: Vec<f32> = (0..m * m)
        .map(|i| if i / m > i % m { 1.0 } else { 0.0 })
        .collect();
    let lower = tensor2(lower, [m, m], device);
    let mut total: Option<Tensor<1>> = None;
    let mut rayleigh = vec![0.0; m];
    let mut r0 = 0;
    for s in shapes {
        let n = s.points.len();
        let r1 = r0 + n;
        let phi = Tensor::cat(
            vec![
                Tensor::<2>::ones([n, 1], device),
                h.clone().slice([r0..r1, 0..m - 1]),
            ],
            1,
        );
        let grad = Tensor::cat(
            vec![
                Tensor::<2>::zeros([3 * n, 1], device),
                Tensor::cat(
                    (0..3)
                        .map(|d| g.clone().slice([d * rows + r0..d * rows + r1, 0..m - 1]))
                        .collect(),
                    0,
                ),
            ],
            1,
        );
        let wm = tensor2(s.mass.iter().map(|&w| w as f32).collect(), [n, 1], device);
        let wk = tensor2(
            (0..3)
                .flat_map(|_| s.stiffness.iter().map(|&w| w as f32))
                .collect(),
            [3 * n, 1],
            device,
        );
        let m_ld = (phi.clone() * wm.clone())
            .transpose()
            .matmul(phi.clone().detach());
        let k_ld = (grad.clone() * wk.clone())
            .transpose()
            .matmul(grad.clone().detach());
        let diag_m = (phi.square() * wm).sum_dim(0).reshape([m]);
        let diag_k = (grad.square() * wk).sum_dim(0).reshape([m]);
        let to64 = |t: &Tensor<2>| -> Result<Vec<f64>> {
            Ok(to_f32(t.clone().detach().into_data())?
                .into_iter()
                .map(f64::from)
                .collect())
        };
        let gm = to64(&m_ld)?;
        let gk = to64(&k_ld)?;
        let (order, c) = ordered_gram_schmidt(&gm, &gk, m);
        let mut kpsi = vec![0.0; m * m];
        for a in 0..m {
            for b in 0..m {
                let mut v = 0.0;
                for i in 0..m {
                    for j in 0..m {
                        v += c[i * m + a] * gk[i * m + j] * c[j * m + b];
                    }
                }
                kpsi[a * m + b] = v;
            }
        }
        let c_t = tensor2(c.iter().map(|&v| v as f32).collect(), [m, m], device);
        let kpsi_t = tensor2(kpsi.iter().map(|&v| v as f32).collect(), [m, m], device);
        let idx: Tensor<1, Int> = Tensor::from_data(
            TensorData::new(order.iter().map(|&o| o as i64).collect(), [m]),
            device,
        );
        let a = m_ld.matmul(c_t.clone()).select(0, idx.clone()) * lower.clone();
        let b = k_ld.matmul(c_t).select(0, idx.clone()) * lower.clone();
        let norm = diag_m.select(0, idx.clone()) - a.clone().square().sum_dim(1).reshape([m]);
        let num = diag_k.select(0, idx) - (a.clone() * b).sum_dim(1).reshape([m]).mul_scalar(2.0)
            + (a.clone().matmul(kpsi_t) * a).sum_dim(1).reshape([m]);
        // Relative floor: a function collapsing onto the earlier ones has a large quotient,
        // not a division by zero.
        let floor = 1e-9 * gm[0].abs().max(f64::MIN_POSITIVE);
        let rq = num.slice(1..m) / norm.slice(1..m).clamp_min(floor as f32);
        let values = to_f32(rq.clone().detach().into_data())?;
        for (t, v) in values.iter().enumerate() {
            rayleigh[t + 1] += *v as f64 / shapes.len() as f64;
        }
        let term = rq.clamp_min(1e-12f32).log().sum();
        total = Some(match total {
            None => term,
            Some(acc) => acc + term,
        });
        r0 = r1;
    }
    let loss = total
        .ok_or_else(|| Error::Data("a batch without shapes".into()))?
        .div_scalar(shapes.len() as f64);
    Ok((loss, rayleigh))
}

/// The training loss of one shape and its per-position Rayleigh quotients, as the trainer's
/// tensor formulas compute them (for checking them against a direct computation).
pub fn loss_on(weights: &ShapeFieldWeights, shape: &ShapeSample) -> Result<(f64, Vec<f64>)> {
    weights.validate()?;
    let device = Device::flex().autodiff();
    let model = ShapeModel {
        net: FieldNet {
            layers: crate::field::linear_layers(&weights.layers, &device),
        },
        meta: weights.clone(),
    };
    let shapes = std::slice::from_ref(shape);
    check_samples(shapes, weights)?;
    let (loss, rayleigh) = batch_loss(&model, shapes, &device)?;
    Ok((to_f32(loss.into_data())?[0] as f64, rayleigh))
}

/// A freshly initialized field (what training starts from), as plain numbers.
pub fn initial_weights(
    config: &ShapeNetConfig,
    domain: &ShapeDomain,
    seed: u64,
) -> Result<ShapeFieldWeights> {
    config.validate()?;
    ShapeModel::new(config, domain, seed, &Device::flex()).to_weights()
}

/// The field's m functions at the points of `shape` (row-major P × m, the constant first) and
/// their gradients by forward-mode tangents (row-major 3 × P × m, direction-major), in burn
/// without autodiff: the values and gradients training sees.
pub fn values_and_gradients(
    weights: &ShapeFieldWeights,
    shape: &ShapeSample,
) -> Result<(Vec<f64>, Vec<f64>)> {
    weights.validate()?;
    weights.check_beta(&shape.beta)?;
    let device = Device::flex();
    let (x, t, rows) = inputs(weights, std::slice::from_ref(shape));
    let width = weights.input_dim();
    let layers = crate::field::linear_layers(&weights.layers, &device);
    let (h, g) = forward_tangents(
        &layers,
        weights.activation,
        tensor2(x, [rows, width], &device),
        tensor2(t, [3 * rows, width], &device),
    );
    let m = weights.functions;
    let hv = to_f32(h.into_data())?;
    let gv = to_f32(g.into_data())?;
    let mut values = vec![0.0; rows * m];
    let mut grads = vec![0.0; 3 * rows * m];
    for p in 0..rows {
        values[p * m] = 1.0;
        for i in 1..m {
            values[p * m + i] = hv[p * (m - 1) + i - 1] as f64;
            for d in 0..3 {
                grads[(d * rows + p) * m + i] = gv[(d * rows + p) * (m - 1) + i - 1] as f64;
            }
        }
    }
    Ok((values, grads))
}

/// The Rayleigh quotients of the orthogonalized functions on one shape's cubature and their
/// mass Gram matrix (row-major m × m; the identity when the orthogonalization is right), with
/// the training loss's order and coefficients ([`ordered_gram_schmidt`]).
pub fn orthogonalized_rayleigh(
    weights: &ShapeFieldWeights,
    shape: &ShapeSample,
) -> Result<(Vec<f64>, Vec<f64>)> {
    let (values, grads) = values_and_gradients(weights, shape)?;
    let m = weights.functions;
    let rows = shape.points.len();
    let mut gm = vec![0.0; m * m];
    let mut gk = vec![0.0; m * m];
    for p in 0..rows {
        for i in 0..m {
            for j in 0..m {
                gm[i * m + j] += shape.mass[p] * values[p * m + i] * values[p * m + j];
                gk[i * m + j] += shape.stiffness[p]
                    * (0..3)
                        .map(|d| grads[(d * rows + p) * m + i] * grads[(d * rows + p) * m + j])
                        .sum::<f64>();
            }
        }
    }
    let (_, c) = ordered_gram_schmidt(&gm, &gk, m);
    let quad = |g: &[f64], a: usize, b: usize| -> f64 {
        let mut s = 0.0;
        for i in 0..m {
            for j in 0..m {
                s += c[i * m + a] * g[i * m + j] * c[j * m + b];
            }
        }
        s
    };
    let gram: Vec<f64> = (0..m * m).map(|i| quad(&gm, i / m, i % m)).collect();
    let rq: Vec<f64> = (0..m).map(|t| quad(&gk, t, t) / quad(&gm, t, t)).collect();
    Ok((rq, gram))
}
