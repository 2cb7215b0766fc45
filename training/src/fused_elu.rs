//! ELU and its slope as fused operations on burn's flex backend, forward and backward.
//!
//! Why: flex runs every elementwise operation as its own single-threaded scalar pass, and
//! burn's autodiff has no fused ELU (it has one for ReLU and GELU). Composed from primitives,
//! ELU and its backward are eight passes over each hidden layer's activations with glibc's
//! scalar `expf`; on the LiCROM MLP that was most of a training step (the matrix products
//! were a fifth). Here ELU is one pass (vectorized exponential, both cores) and its backward
//! another, which needs only the output: ELU'(z) = 1 where ELU(z) > 0 and ELU(z) + 1 elsewhere.
//! The forward-mode tangents (the gradient losses) also need ELU'(z) as a differentiable
//! tensor: a second node, whose backward (ELU'') is taken from z.
//!
//! burn offers no fused elementwise kernels for flex, so the kernels are written here, on a
//! vectorizable exponential, as a burn backend extension (`#[backend_extension]`) with its own
//! autodiff nodes. Other backends (wgpu, with its own kernel fusion) take the composed forms.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, unary};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, DispatchDevice, Flex, TensorMetadata, backend_extension};
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

/// The fused operations. The default bodies compose burn primitives (any backend); flex
/// replaces them with the fused kernels, and autodiff records each forward as one node whose
/// backward is the matching `…_backward`.
#[backend_extension(Flex, Autodiff)]
pub trait FusedElu: Backend {
    /// ELU(z) = z for z > 0, eᶻ − 1 elsewhere.
    fn fused_elu(z: FloatTensor<Self>) -> FloatTensor<Self> {
        compose_elu::<Self>(z)
    }

    /// grad ⊙ ELU'(z) from the output y = ELU(z): ELU'(z) = min(y, 0) + 1.
    fn fused_elu_backward(output: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        compose_elu_backward::<Self>(output, grad)
    }

    /// ELU'(z) = 1 for z > 0, eᶻ elsewhere: the slope the forward-mode tangents multiply by.
    fn fused_elu_slope(z: FloatTensor<Self>) -> FloatTensor<Self> {
        compose_elu_slope::<Self>(z)
    }

    /// grad ⊙ ELU''(z) from z itself: ELU''(z) = eᶻ for z < 0, 0 elsewhere. (Not from the
    /// slope: it rounds to 1 for −6e-8 < z < 0, where ELU'' is 1, not 0.)
    fn fused_elu_slope_backward(
        z: FloatTensor<Self>,
        grad: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        compose_elu_slope_backward::<Self>(z, grad)
    }
}

/// ELU of a tensor: the fused kernels on flex (with or without autodiff), the composed form
/// elsewhere (identical values up to the exponential's last bit).
pub fn elu(z: Tensor<2>) -> Tensor<2> {
    if on_flex(&z) {
        Tensor::from_dispatch(<burn::backend::Dispatch as FusedElu>::fused_elu(
            z.into_dispatch(),
        ))
    } else {
        composed_elu_with_slope(z).0
    }
}

/// (ELU(z), ELU′(z)), both differentiable (a loss on forward-mode tangents differentiates
/// through the slope): two fused nodes on flex, the composed form elsewhere.
pub fn elu_with_slope(z: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    if on_flex(&z) {
        let slope = Tensor::from_dispatch(<burn::backend::Dispatch as FusedElu>::fused_elu_slope(
            z.clone().into_dispatch(),
        ));
        (elu(z), slope)
    } else {
        composed_elu_with_slope(z)
    }
}

/// (relu(z) + e − 1, e) with e = e^{min(z, 0)}, in burn primitives.
fn composed_elu_with_slope(z: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    let e = z.clone().clamp_max(0.0).exp();
    (
        burn::tensor::activation::relu(z) + e.clone().sub_scalar(1.0),
        e,
    )
}

fn on_flex(z: &Tensor<2>) -> bool {
    match z.device().as_dispatch() {
        DispatchDevice::Flex(_) => true,
        DispatchDevice::Autodiff(inner) => matches!(**inner, DispatchDevice::Flex(_)),
        #[allow(unreachable_patterns)]
        _ => false,
    }
}

/// Elements per parallel task: large enough that a task outweighs rayon's hand-over.
const CHUNK: usize = 1 << 14;

impl FusedElu for Flex {
    fn fused_elu(z: FloatTensor<Self>) -> FloatTensor<Self> {
        if z.dtype() != DType::F32 {
            return compose_elu::<Flex>(z);
        }
        map_f32(z, elu_loop)
    }

    fn fused_elu_backward(output: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        if grad.dtype() != DType::F32 || output.dtype() != DType::F32 {
            return compose_elu_backward::<Flex>(output, grad);
        }
        scale_f32(grad, output, elu_backward_loop)
    }

    fn fused_elu_slope(z: FloatTensor<Self>) -> FloatTensor<Self> {
        if z.dtype() != DType::F32 {
            return compose_elu_slope::<Flex>(z);
        }
        map_f32(z, slope_loop)
    }

    fn fused_elu_slope_backward(
        z: FloatTensor<Self>,
        grad: FloatTensor<Self>,
    ) -> FloatTensor<Self> {
        if grad.dtype() != DType::F32 || z.dtype() != DType::F32 {
            return compose_elu_slope_backward::<Flex>(z, grad);
        }
        scale_f32(grad, z, slope_backward_loop)
    }
}

/// `kernel` over a tensor's values in place, in parallel chunks, vectorized.
/// (Generic, not a `fn` pointer: the kernel must inline into the AVX2 body to vectorize there.)
fn map_f32(t: FloatTensor<Flex>, kernel: impl Fn(&mut [f32]) + Sync) -> FloatTensor<Flex> {
    let mut out = writable(t);
    let n = out.layout().num_elements();
    out.storage_mut::<f32>()[..n]
        .par_chunks_mut(CHUNK)
        .for_each(|chunk| vectorized(|| kernel(chunk)));
    out
}

/// `kernel(grad, by)` over matching chunks of two tensors of one shape, in place in `grad`.
fn scale_f32(
    grad: FloatTensor<Flex>,
    by: FloatTensor<Flex>,
    kernel: impl Fn(&mut [f32], &[f32]) + Sync,
) -> FloatTensor<Flex> {
    assert_eq!(by.shape(), grad.shape(), "ELU backward: shapes differ");
    let by = if by.layout().contiguous_offsets().is_some() {
        by
    } else {
        by.to_contiguous()
    };
    let y = by.as_slice::<f32>().expect("contiguous f32");
    let mut grad = writable(grad);
    let n = grad.layout().num_elements();
    grad.storage_mut::<f32>()[..n]
        .par_chunks_mut(CHUNK)
        .zip(y.par_chunks(CHUNK))
        .for_each(|(g, y)| vectorized(|| kernel(g, y)));
    grad
}

/// The trait's default bodies, composed from burn primitives (also flex's f64 path).
/// ELU'(z) = e^{min(z, 0)}, the exponential the value and ELU'' are built on too.
fn compose_elu_slope<B: Backend>(z: FloatTensor<B>) -> FloatTensor<B> {
    B::float_exp(B::float_clamp_max(z, 0.0.into()))
}

fn compose_elu<B: Backend>(z: FloatTensor<B>) -> FloatTensor<B> {
    let e = compose_elu_slope::<B>(z.clone());
    B::float_add(B::relu(z), B::float_sub_scalar(e, 1.0.into()))
}

/// grad ⊙ ELU''(z), ELU''(z) = eᶻ · [z < 0], where the step is 1 − ⌈clamp(z, 0, 1)⌉
/// (no comparison primitives needed).
fn compose_elu_slope_backward<B: Backend>(
    z: FloatTensor<B>,
    grad: FloatTensor<B>,
) -> FloatTensor<B> {
    let e = compose_elu_slope::<B>(z.clone());
    let at_or_above = B::float_ceil(B::float_clamp(z, 0.0.into(), 1.0.into()));
    let below = B::float_neg(B::float_sub_scalar(at_or_above, 1.0.into()));
    B::float_mul(grad, B::float_mul(e, below))
}

fn compose_elu_backward<B: Backend>(
    output: FloatTensor<B>,
    grad: FloatTensor<B>,
) -> FloatTensor<B> {
    let slope = B::float_add_scalar(B::float_clamp_max(output, 0.0.into()), 1.0.into());
    B::float_mul(grad, slope)
}

/// A contiguous tensor at offset 0 that this call may overwrite (copied only when shared or
/// strided).
fn writable(t: FloatTensor<Flex>) -> FloatTensor<Flex> {
    let plain = t.is_contiguous()
        && t.layout().start_offset() == 0
        && t.storage::<f32>().len() == t.layout().num_elements();
    if plain { t } else { t.to_contiguous() }
}

/// Runs `body` compiled for AVX2 and FMA where the CPU has them. The kernels are plain
/// arithmetic loops that the compiler vectorizes either way, with no `mul_add`, so both paths
/// give the same bits.
#[inline(always)]
fn vectorized(body: impl FnOnce()) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the features the function is compiled for were just detected.
        return unsafe { with_avx2_fma(body) };
    }
    body();
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn with_avx2_fma(body: impl FnOnce()) {
    body();
}

#[inline(always)]
fn elu_loop(values: &mut [f32]) {
    for v in values {
        let x = *v;
        let e = exp_nonpositive(x.min(0.0)) - 1.0;
        // NaN stays NaN (the minimum above turned it into 0).
        *v = if x > 0.0 || x.is_nan() { x } else { e };
    }
}

/// ELU'(x) in place: 1 for x > 0, eˣ elsewhere (NaN stays NaN).
#[inline(always)]
fn slope_loop(values: &mut [f32]) {
    for v in values {
        let x = *v;
        let e = exp_nonpositive(x.min(0.0));
        *v = if x.is_nan() {
            x
        } else if x > 0.0 {
            1.0
        } else {
            e
        };
    }
}

/// grad ← grad ⊙ ELU''(z): eᶻ where z < 0, 0 elsewhere (NaN stays NaN).
#[inline(always)]
fn slope_backward_loop(grad: &mut [f32], z: &[f32]) {
    for (g, &z) in grad.iter_mut().zip(z) {
        let e = exp_nonpositive(z.min(0.0));
        *g *= if z.is_nan() {
            z
        } else if z < 0.0 {
            e
        } else {
            0.0
        };
    }
}

/// eˣ for x ≤ 0, the only arguments ELU takes its exponential of: Cephes' single-precision
/// polynomial on a Cody–Waite reduced argument (≈ 1 ulp), written without calls or branches
/// so that a loop over it vectorizes (glibc's `expf` is a call per value). Below −87 the
/// result is clamped at e⁻⁸⁷ ≈ 1.6e-38, which leaves eˣ − 1 = −1 exactly in f32.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding and subtracting 1.5·2²³ rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    let x = x.max(-87.0);
    let shifted = x * LOG2_E + ROUND;
    let n = shifted - ROUND;
    // n as an integer, from the shifted float's low bits (`as i32` would saturate per lane
    // and keep the loop scalar).
    let exponent = shifted.to_bits() as i32 - ROUND.to_bits() as i32;
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_2e-4_f32;
    p = p * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let poly = p * r * r + r + 1.0;
    // 2ⁿ from its exponent bits: n ∈ [−126, 0], a normal float.
    f32::from_bits(((exponent + 127) as u32) << 23) * poly
}

/// grad ← grad ⊙ (1 where y > 0, y + 1 elsewhere).
#[inline(always)]
fn elu_backward_loop(grad: &mut [f32], y: &[f32]) {
    for (g, &y) in grad.iter_mut().zip(y) {
        *g *= if y > 0.0 { 1.0 } else { y + 1.0 };
    }
}

impl<B: Backend + FusedElu, C: CheckpointStrategy> FusedElu for Autodiff<B, C> {
    fn fused_elu(z: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<B, C>(z, Saved::Output, B::fused_elu, B::fused_elu_backward)
    }

    fn fused_elu_slope(z: FloatTensor<Self>) -> FloatTensor<Self> {
        tracked::<B, C>(
            z,
            Saved::Input,
            B::fused_elu_slope,
            B::fused_elu_slope_backward,
        )
    }
}

/// Which tensor a node keeps for its backward.
#[derive(Debug, Clone, Copy)]
enum Saved {
    Input,
    Output,
}

/// A unary node's backward from one saved tensor: grad_in = `backward`(saved, grad_out).
#[derive(Debug)]
struct FromSaved<B: Backend> {
    backward: fn(FloatTensor<B>, FloatTensor<B>) -> FloatTensor<B>,
}

impl<B: Backend> Backward<B, 1> for FromSaved<B> {
    type State = FloatTensor<B>;

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let saved = ops.state;
        unary::<B, _>(ops.parents, ops.node, grads, |grad| {
            (self.backward)(saved, grad)
        });
    }
}

/// `forward` recorded as one autodiff node that keeps its input or its output.
fn tracked<B: Backend, C: CheckpointStrategy>(
    z: FloatTensor<Autodiff<B, C>>,
    saved: Saved,
    forward: fn(FloatTensor<B>) -> FloatTensor<B>,
    backward: fn(FloatTensor<B>, FloatTensor<B>) -> FloatTensor<B>,
) -> FloatTensor<Autodiff<B, C>> {
    let node = FromSaved { backward };
    match node.prepare::<C>([z.node()]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let input = z.into_primitive();
            match saved {
                Saved::Input => prep.finish(input.clone(), forward(input)),
                Saved::Output => {
                    let output = forward(input);
                    prep.finish(output.clone(), output)
                }
            }
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(z.into_primitive())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn values() -> Vec<f32> {
        let mut v: Vec<f32> = (0..1000).map(|i| (i as f32 - 500.0) * 0.021).collect();
        v.extend([-80.0, -200.0, 1e-30, -1e-30, 0.0, -0.0, 90.0]);
        v
    }

    fn composed(z: Tensor<2>) -> Tensor<2> {
        composed_elu_with_slope(z).0
    }

    fn slope(z: Tensor<2>) -> Tensor<2> {
        elu_with_slope(z).1
    }

    fn composed_slope(z: Tensor<2>) -> Tensor<2> {
        composed_elu_with_slope(z).1
    }

    fn read(t: Tensor<2>) -> Vec<f32> {
        crate::field::to_f32(t.into_data()).expect("f32")
    }

    /// Within a few ulp of the larger of |expected| and 1 (eᶻ − 1 loses relative precision
    /// near 0 in either form).
    fn assert_close(got: &[f32], expected: &[f32], what: &str) {
        assert_eq!(got.len(), expected.len());
        for (i, (g, e)) in got.iter().zip(expected).enumerate() {
            let err = (g - e).abs();
            assert!(
                err <= 4.0 * f32::EPSILON * e.abs().max(1.0),
                "{what} [{i}]: {g} against {e}"
            );
        }
    }

    /// The exponential against f64's on [−87, 0] (2²⁰ points, the clamp's edge included), in
    /// ulp of the f32 result; and the vectorized (AVX2) and plain loops give the same bits.
    #[test]
    fn the_vectorized_exponential_is_within_an_ulp_and_a_half() {
        let count = 1 << 20;
        let xs: Vec<f32> = (0..=count)
            .map(|i| -87.0 * i as f32 / count as f32)
            .collect();
        let mut worst = 0f64;
        for &x in &xs {
            let got = exp_nonpositive(x) as f64;
            let exact = (x as f64).exp();
            let ulp = (exact as f32).abs() as f64 * f32::EPSILON as f64;
            worst = worst.max((got - exact).abs() / ulp);
        }
        // Measured 0.67 ulp.
        assert!(worst <= 1.5, "{worst} ulp");
        let (mut a, mut b) = (xs.clone(), xs);
        vectorized(|| elu_loop(&mut a));
        elu_loop(&mut b);
        assert!(a.iter().zip(&b).all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    /// The fused kernels (value and slope) against the composed forms (glibc's expf), the tail
    /// lanes included (the length is not a multiple of 8); a transposed (strided) input gives
    /// the transpose of the plain result exactly; NaN and ±∞ come through as ELU defines them.
    #[test]
    fn the_fused_elu_is_the_composed_one() {
        let device = Device::flex();
        let v = values();
        let n = v.len();
        let z = Tensor::<2>::from_data(TensorData::new(v.clone(), [n, 1]), &device);
        assert_close(&read(elu(z.clone())), &read(composed(z.clone())), "values");
        assert_close(&read(slope(z.clone())), &read(composed_slope(z)), "slopes");
        let block = Tensor::<2>::from_data(TensorData::new(v[..1000].to_vec(), [40, 25]), &device);
        assert_eq!(
            read(elu(block.clone().transpose())),
            read(elu(block).transpose())
        );
        let special = Tensor::<2>::from_data(
            TensorData::new(vec![f32::NAN, f32::INFINITY, f32::NEG_INFINITY], [3, 1]),
            &device,
        );
        let s = read(elu(special));
        assert!(s[0].is_nan());
        assert_eq!((s[1], s[2]), (f32::INFINITY, -1.0));
    }

    /// f64 tensors take the composed default bodies (the fused kernels are f32): values,
    /// slopes and both gradients agree with the f32 kernels to f32 precision.
    #[test]
    fn f64_tensors_take_the_composed_bodies() {
        let device = Device::flex().autodiff();
        let v = values();
        let n = v.len();
        let run = |wide: bool| -> Vec<Vec<f64>> {
            let z = if wide {
                let z = Tensor::<2>::from_data(TensorData::new(v.clone(), [n, 1]), &device)
                    .cast(burn::tensor::FloatDType::F64);
                assert_eq!(z.dtype(), DType::F64);
                z
            } else {
                Tensor::<2>::from_data(TensorData::new(v.clone(), [n, 1]), &device)
            }
            .require_grad();
            let (y, s) = elu_with_slope(z.clone());
            let grads = (y.clone().sum() + s.clone().sum()).backward();
            [y, s, z.grad(&grads).expect("a gradient")]
                .into_iter()
                .map(|t| {
                    t.into_data()
                        .convert::<f64>()
                        .try_to_vec::<f64>()
                        .expect("f64")
                })
                .collect()
        };
        let (f32s, f64s) = (run(false), run(true));
        for (a, b) in f32s.iter().zip(&f64s) {
            for (i, (a, b)) in a.iter().zip(b).enumerate() {
                // Off ELU'' 's jump at 0, where the two forms take different sides.
                if v[i] != 0.0 {
                    assert!(
                        (a - b).abs() <= 1e-6 * b.abs().max(1.0),
                        "[{i}] {a} against {b}"
                    );
                }
            }
        }
    }

    /// The autodiff nodes' backward against autodiff through the composed form:
    /// ∂/∂z Σ w ⊙ ELU(z) = w ⊙ ELU'(z) and ∂/∂z Σ w ⊙ ELU'(z) = w ⊙ ELU''(z), with the input
    /// used twice (its gradients add).
    #[test]
    fn the_fused_backward_is_the_composed_one() {
        let device = Device::flex().autodiff();
        let v = values();
        let n = v.len();
        let w: Vec<f32> = (0..n).map(|i| ((i * 7 % 13) as f32 - 6.0) * 0.3).collect();
        let w = Tensor::<2>::from_data(TensorData::new(w, [n, 1]), &device);
        let grad_of = |f: fn(Tensor<2>) -> Tensor<2>| {
            let z =
                Tensor::<2>::from_data(TensorData::new(v.clone(), [n, 1]), &device).require_grad();
            let loss = (f(z.clone()) * w.clone()).sum() + (z.clone() * 0.5).sum();
            let grads = loss.backward();
            read(z.grad(&grads).expect("a gradient"))
        };
        assert_close(&grad_of(elu), &grad_of(composed), "gradients");
        // ELU'' jumps at 0: the fused node takes its right value there, the composed form
        // (clamp_max passes the gradient at equality) its left one.
        let off_zero = |g: Vec<f32>| -> Vec<f32> {
            g.into_iter()
                .zip(&v)
                .filter(|(_, z)| **z != 0.0)
                .map(|(g, _)| g)
                .collect()
        };
        assert_close(
            &off_zero(grad_of(slope)),
            &off_zero(grad_of(composed_slope)),
            "slope gradients",
        );
    }
}
