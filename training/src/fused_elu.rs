//! ELU as one fused operation on burn's flex backend, forward and backward.
//!
//! Why: flex runs every elementwise operation as its own single-threaded scalar pass, and
//! burn's autodiff has no fused ELU (it has one for ReLU and GELU). Composed from primitives,
//! ELU and its backward are eight passes over each hidden layer's activations with glibc's
//! scalar `expf`; on the LiCROM MLP that was most of a training step (the matrix products
//! were a fifth). Here ELU is one pass (vectorized exponential, both cores) and its backward
//! another, which needs only the output: ELU'(z) = 1 where ELU(z) > 0 and ELU(z) + 1 elsewhere.
//!
//! burn offers no fused elementwise kernels for flex, so the two kernels are written here, on
//! a vectorizable exponential, as a burn backend extension (`#[backend_extension]`) with its
//! own autodiff node. Other backends (wgpu, with its own kernel fusion) take the composed form.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, unary};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, DispatchDevice, Flex, TensorMetadata, backend_extension};
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

/// The two fused operations. The default bodies compose burn primitives (any backend); flex
/// replaces them with the fused kernels, and autodiff records the forward as one node whose
/// backward is [`FusedElu::fused_elu_backward`].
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
}

/// ELU of a tensor: the fused kernels on flex (with or without autodiff), the composed form
/// elsewhere (identical values up to the exponential's last bit).
pub fn elu(z: Tensor<2>) -> Tensor<2> {
    if on_flex(&z) {
        Tensor::from_dispatch(<burn::backend::Dispatch as FusedElu>::fused_elu(
            z.into_dispatch(),
        ))
    } else {
        elu_with_slope(z).0
    }
}

/// (ELU(z), ELU′(z)) = (relu(z) + e − 1, e) with e = e^{min(z, 0)}, composed from burn
/// primitives: the forward-mode tangents need the slope as a differentiable tensor (a loss on
/// them differentiates through it), which the fused node does not give.
pub fn elu_with_slope(z: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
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
        let mut out = writable(z);
        let n = out.layout().num_elements();
        out.storage_mut::<f32>()[..n]
            .par_chunks_mut(CHUNK)
            .for_each(elu_in_place);
        out
    }

    fn fused_elu_backward(output: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        if grad.dtype() != DType::F32 || output.dtype() != DType::F32 {
            return compose_elu_backward::<Flex>(output, grad);
        }
        assert_eq!(output.shape(), grad.shape(), "ELU backward: shapes differ");
        let output = if output.layout().contiguous_offsets().is_some() {
            output
        } else {
            output.to_contiguous()
        };
        let y = output.as_slice::<f32>().expect("contiguous f32");
        let mut grad = writable(grad);
        let n = grad.layout().num_elements();
        grad.storage_mut::<f32>()[..n]
            .par_chunks_mut(CHUNK)
            .zip(y.par_chunks(CHUNK))
            .for_each(|(g, y)| elu_backward_in_place(g, y));
        grad
    }
}

/// The trait's default bodies, composed from burn primitives (also flex's f64 path).
fn compose_elu<B: Backend>(z: FloatTensor<B>) -> FloatTensor<B> {
    let e = B::float_exp(B::float_clamp_max(z.clone(), 0.0.into()));
    B::float_add(B::relu(z), B::float_sub_scalar(e, 1.0.into()))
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

/// ELU in place, on AVX2 and FMA where the CPU has them (the loop body is plain arithmetic
/// that the compiler vectorizes either way; no `mul_add`, so both paths give the same bits).
fn elu_in_place(values: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the features the function is compiled for were just detected.
        return unsafe { elu_in_place_avx2(values) };
    }
    elu_loop(values);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn elu_in_place_avx2(values: &mut [f32]) {
    elu_loop(values);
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
fn elu_backward_in_place(grad: &mut [f32], y: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: as above.
        return unsafe { elu_backward_avx2(grad, y) };
    }
    elu_backward_loop(grad, y);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn elu_backward_avx2(grad: &mut [f32], y: &[f32]) {
    elu_backward_loop(grad, y);
}

#[inline(always)]
fn elu_backward_loop(grad: &mut [f32], y: &[f32]) {
    for (g, &y) in grad.iter_mut().zip(y) {
        *g *= if y > 0.0 { 1.0 } else { y + 1.0 };
    }
}

impl<B: Backend + FusedElu, C: CheckpointStrategy> FusedElu for Autodiff<B, C> {
    fn fused_elu(z: FloatTensor<Self>) -> FloatTensor<Self> {
        /// The node's backward: the output is its whole state.
        #[derive(Debug)]
        struct EluBackward;

        impl<B: Backend + FusedElu> Backward<B, 1> for EluBackward {
            type State = FloatTensor<B>;

            fn backward(
                self,
                ops: Ops<Self::State, 1>,
                grads: &mut Gradients,
                _checkpointer: &mut Checkpointer,
            ) {
                let output = ops.state;
                unary::<B, _>(ops.parents, ops.node, grads, |grad| {
                    B::fused_elu_backward(output, grad)
                });
            }
        }

        match EluBackward
            .prepare::<C>([z.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => {
                let output = B::fused_elu(z.into_primitive());
                prep.finish(output.clone(), output)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::fused_elu(z.into_primitive())),
        }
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
        elu_with_slope(z).0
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
        elu_in_place(&mut a);
        elu_loop(&mut b);
        assert!(a.iter().zip(&b).all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    /// The fused kernel against the composed form (glibc's expf), the tail lanes included
    /// (the length is not a multiple of 8); a transposed (strided) input gives the transpose of
    /// the plain result exactly; NaN and ±∞ come through as ELU defines them.
    #[test]
    fn the_fused_elu_is_the_composed_one() {
        let device = Device::flex();
        let v = values();
        let n = v.len();
        let z = Tensor::<2>::from_data(TensorData::new(v.clone(), [n, 1]), &device);
        assert_close(&read(elu(z.clone())), &read(composed(z)), "values");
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

    /// The autodiff node's backward against autodiff through the composed form:
    /// ∂/∂z Σ w ⊙ ELU(z) = w ⊙ ELU'(z), with the input used twice (its gradients add).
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
    }
}
