//! Evaluating a trained shape-space field φ(·, β) at many points: the points' input features
//! (f64) in row blocks, each layer one dense product (faer), blocks in parallel. The layers run
//! in f32, the precision the field was trained in: twice the product speed of f64 and a cheaper
//! exponential in ELU, which dominates at these widths. At 50k vertices and 16 functions this
//! is a few tens of milliseconds, where an eigensolve of the same mesh takes seconds.

use crate::error::{Error, Result};
use faer::Mat;
use rayon::prelude::*;
use romflex_training::ShapeFieldWeights;

/// Points per parallel block: large enough for the products to run at full speed.
const BLOCK: usize = 2048;

/// The layers as matrices (inputs × outputs) and bias rows.
struct Layers {
    weights: Vec<Mat<f32>>,
    biases: Vec<Vec<f32>>,
}

impl Layers {
    fn new(field: &ShapeFieldWeights) -> Self {
        let weights = field
            .layers
            .iter()
            .map(|l| Mat::from_fn(l.inputs, l.outputs, |i, o| l.weight[i * l.outputs + o]))
            .collect();
        let biases = field.layers.iter().map(|l| l.bias.clone()).collect();
        Layers { weights, biases }
    }
}

/// ∂φ/∂X_d for d = 0, 1, 2, each points × m.
pub type Gradients = [Mat<f64>; 3];

/// φ(X_p, β) for every point: `points.len() × m`, column 0 the constant 1.
pub fn evaluate(field: &ShapeFieldWeights, points: &[[f64; 3]], beta: &[f64]) -> Result<Mat<f64>> {
    let (values, _) = run(field, points, beta, false)?;
    Ok(values)
}

/// φ(X_p, β) and its gradients ∂φ/∂X_d (d = 0, 1, 2), each `points.len() × m`, by forward-mode
/// tangents through the layers (the constant's gradient is 0): what a projection onto a mesh's
/// P1 space in the energy norm reads, at about four evaluations' cost.
pub fn evaluate_with_gradients(
    field: &ShapeFieldWeights,
    points: &[[f64; 3]],
    beta: &[f64],
) -> Result<(Mat<f64>, Gradients)> {
    let (values, grads) = run(field, points, beta, true)?;
    Ok((values, grads.expect("tangents were asked for")))
}

/// The network on row blocks of points. With `tangents`, each block carries its three
/// X-tangents as extra rows below the values (one product per layer for all four; no bias on
/// the tangent rows, which ELU scales by σ'(z) = 1 for z > 0, e^z = σ(z) + 1 otherwise).
fn run(
    field: &ShapeFieldWeights,
    points: &[[f64; 3]],
    beta: &[f64],
    tangents: bool,
) -> Result<(Mat<f64>, Option<Gradients>)> {
    field.validate().map_err(model_error)?;
    field.check_beta(beta).map_err(model_error)?;
    let beta_hat = field.normalize_beta(beta);
    let layers = Layers::new(field);
    let m = field.functions;
    let width = field.input_dim();
    let streams = if tangents { 4 } else { 1 };
    let blocks: Vec<Vec<f32>> = points
        .par_chunks(BLOCK)
        .map(|chunk| {
            let c = chunk.len();
            let mut row = vec![0.0; width];
            let mut seeds = vec![0.0; 3 * width];
            // The inputs row-major (a point's features contiguous, as they are computed); the
            // layers' outputs column-major (a unit's values contiguous, for bias and σ).
            let mut input = vec![0f32; streams * c * width];
            for (p, &x) in chunk.iter().enumerate() {
                field.features(x, &beta_hat, &mut row);
                let at = |stream: usize| (stream * c + p) * width;
                for (h, &v) in input[at(0)..at(0) + width].iter_mut().zip(&row) {
                    *h = v as f32;
                }
                if tangents {
                    field.feature_tangents(&row, &mut seeds);
                    for (d, seed) in seeds.chunks_exact(width).enumerate() {
                        let out = &mut input[at(d + 1)..at(d + 1) + width];
                        for (h, &v) in out.iter_mut().zip(seed) {
                            *h = v as f32;
                        }
                    }
                }
            }
            // Two buffers for the layers' outputs (column-major, `rows` × width), reused from
            // layer to layer: fresh matrices per layer had cost page faults and zeroing.
            let rows = streams * c;
            let widest = layers.weights.iter().map(|w| w.ncols()).max().unwrap_or(0);
            let (mut current, mut next) = (vec![0f32; rows * widest], vec![0f32; rows * widest]);
            let last = layers.weights.len() - 1;
            for (l, (w, b)) in layers.weights.iter().zip(&layers.biases).enumerate() {
                let lhs = if l == 0 {
                    faer::MatRef::from_row_major_slice(&input, rows, width)
                } else {
                    faer::MatRef::from_column_major_slice(
                        &current[..rows * w.nrows()],
                        rows,
                        w.nrows(),
                    )
                };
                let out = &mut next[..rows * w.ncols()];
                faer::linalg::matmul::matmul(
                    faer::MatMut::from_column_major_slice_mut(out, rows, w.ncols()),
                    faer::Accum::Replace,
                    lhs,
                    w.as_ref(),
                    1.0,
                    faer::Par::Seq,
                );
                for (col, &bias) in out.chunks_exact_mut(rows).zip(b) {
                    let (value, tangent) = col.split_at_mut(c);
                    value.iter_mut().for_each(|v| *v += bias);
                    if l < last {
                        activate(field.activation, value, tangent);
                    }
                }
                std::mem::swap(&mut current, &mut next);
            }
            current.truncate(rows * (m - 1));
            current
        })
        .collect();
    let n = points.len();
    let mut values = Mat::<f64>::zeros(n, m);
    let mut grads = tangents.then(|| std::array::from_fn(|_| Mat::<f64>::zeros(n, m)));
    values.col_mut(0).fill(1.0);
    // Column by column: each output function's values (and tangents) are contiguous in both.
    let copy = |dst: &mut Mat<f64>, j: usize, at: usize, src: &[f32]| {
        let col = dst
            .col_mut(j)
            .try_as_col_major_mut()
            .expect("an owned matrix");
        for (d, &v) in col.as_slice_mut()[at..at + src.len()].iter_mut().zip(src) {
            *d = v as f64;
        }
    };
    let mut at = 0;
    for (chunk, block) in points.chunks(BLOCK).zip(&blocks) {
        let c = chunk.len();
        for (j, col) in block.chunks_exact(streams * c).enumerate() {
            copy(&mut values, j + 1, at, &col[..c]);
            if let Some(g) = grads.as_mut() {
                for (d, gd) in g.iter_mut().enumerate() {
                    copy(gd, j + 1, at, &col[(d + 1) * c..(d + 2) * c]);
                }
            }
        }
        at += c;
    }
    let finite = |x: &Mat<f64>| x.col_iter().all(|c| c.iter().all(|v| v.is_finite()));
    if !finite(&values) || grads.as_ref().is_some_and(|g| !g.iter().all(finite)) {
        return Err(Error::param(
            "model",
            "the shape-space field evaluates to a non-finite value",
        ));
    }
    Ok((values, grads))
}

/// σ applied in place in f32 to the values, and its derivative σ'(z) to each tangent stream
/// (`tangent` holds whole multiples of `value.len()`, possibly none; the f64 definition is
/// [`romflex_training::Activation::apply`]).
fn activate(a: romflex_training::Activation, value: &mut [f32], tangent: &mut [f32]) {
    let c = value.len();
    match a {
        romflex_training::Activation::Elu => {
            elu(value);
            // σ'(z) from σ(z): 1 where σ(z) > 0, σ(z) + 1 = e^z where σ(z) ≤ 0 (so z ≤ 0);
            // min(σ + 1, 1) is both, without a mask.
            for t in tangent.chunks_exact_mut(c) {
                for (t, &e) in t.iter_mut().zip(value.iter()) {
                    *t *= (e + 1.0).min(1.0);
                }
            }
        }
        romflex_training::Activation::Siren { omega0 } => {
            let w = omega0 as f32;
            for t in tangent.chunks_exact_mut(c) {
                for (t, &v) in t.iter_mut().zip(value.iter()) {
                    *t *= w * (w * v).cos();
                }
            }
            value.iter_mut().for_each(|v| *v = (w * *v).sin());
        }
    }
}

/// ELU in place with a branch-free exponential that vectorizes (libm's `expm1f` is a call per
/// element and took most of the evaluation time). Written here: no maintained crate offers a
/// vectorizable f32 exp; this is the textbook range reduction e^x = 2^n e^r, |r| ≤ ln2/2, with
/// a degree-6 Taylor polynomial for e^r (relative error < 2e-7 on r's range, near f32's
/// 6e-8 rounding), for x ≥ −87 (below, e^x − 1 = −1 in f32). n is rounded by adding
/// 1.5 · 2^23, which leaves it in the low mantissa bits, and 2^n is built from those bits with
/// integer lane operations: Rust's saturating `as i32` cast had compiled to eight scalar
/// conversions per vector and cost as much as the polynomial.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn elu(z: &mut [f32]) {
    // 1.5 · 2^23: t = y + SHIFTER has ulp 1 for |y| < 2^22, so t − SHIFTER = round(y).
    const SHIFTER: f32 = 12_582_912.0;
    for v in z.iter_mut() {
        // clamp keeps a NaN a NaN, which the evaluator then reports.
        let x = v.clamp(-87.0, 0.0);
        let t = x * std::f32::consts::LOG2_E + SHIFTER;
        let n = t - SHIFTER;
        let r = x - n * std::f32::consts::LN_2;
        let p = 1.0
            + r * (1.0
                + r * (0.5
                    + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
        // n ∈ [−126, 0] as a two's-complement integer, then the biased exponent n + 127 ≥ 1.
        let k = t.to_bits().wrapping_sub(SHIFTER.to_bits());
        let scale = f32::from_bits(k.wrapping_add(127) << 23);
        let e = p * scale - 1.0;
        *v = if *v > 0.0 { *v } else { e };
    }
}

fn model_error(e: romflex_training::Error) -> Error {
    Error::param("model", e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The network in f64 ([`ShapeFieldWeights::evaluate_f64`]): functions 1..m at x.
    fn plain_f64(field: &ShapeFieldWeights, x: [f64; 3], beta: &[f64]) -> Vec<f64> {
        field.evaluate_f64(x, &field.normalize_beta(beta))
    }

    /// The f32 forward-mode gradients against central differences of the f64 network (step
    /// 1e-5 of the unit extent: truncation and rounding both ~1e-9 relative, far below f32's
    /// 6e-8), worst over 300 points relative to the gradients' largest entry.
    fn check_gradients(field: &ShapeFieldWeights, beta: &[f64]) -> f64 {
        let points: Vec<[f64; 3]> = (0..300)
            .map(|i| {
                let t = i as f64 / 300.0;
                let xh = [0.9 * t - 0.4, 0.3 * (7.0 * t).sin(), 0.2 * (11.0 * t).cos()];
                std::array::from_fn(|d| field.center[d] + xh[d] / field.scale)
            })
            .collect();
        let (values, grads) = evaluate_with_gradients(field, &points, beta).unwrap();
        assert_eq!(values, evaluate(field, &points, beta).unwrap());
        let h = 1e-5 / field.scale;
        let scale = (0..3)
            .flat_map(|d| grads[d].col_iter().flat_map(|c| c.iter().copied()))
            .fold(0.0f64, |a, v| a.max(v.abs()));
        let mut worst: f64 = 0.0;
        for (i, p) in points.iter().enumerate() {
            for d in 0..3 {
                assert_eq!(grads[d][(i, 0)], 0.0, "the constant has no gradient");
                let (mut plus, mut minus) = (*p, *p);
                plus[d] += h;
                minus[d] -= h;
                let (fp, fm) = (plain_f64(field, plus, beta), plain_f64(field, minus, beta));
                for j in 1..values.ncols() {
                    let fd = (fp[j - 1] - fm[j - 1]) / (2.0 * h);
                    worst = worst.max((grads[d][(i, j)] - fd).abs() / scale);
                }
            }
        }
        worst
    }

    #[test]
    fn forward_gradients_match_differences() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/shape_space");
        let mut field = ShapeFieldWeights::load(&dir.join("box_field.json")).unwrap();
        let beta = [1.1];
        let elu = check_gradients(&field, &beta);
        eprintln!("ELU field: worst gradient error {elu:e} of the gradients' scale");
        assert!(elu < 3e-6, "ELU tangents off by {elu:e}");
        // The same layers as a SIREN (small weights keep sin's argument moderate).
        field.activation = romflex_training::Activation::Siren { omega0: 3.0 };
        let siren = check_gradients(&field, &beta);
        eprintln!("SIREN: worst gradient error {siren:e}");
        assert!(siren < 6e-6, "SIREN tangents off by {siren:e}");
    }

    /// The Fourier features (wide's vectorized sin_cos, four frequencies at a time) against
    /// libm's sin and cos, with a frequency count that leaves a partial group and arguments
    /// up to ~60 rad.
    #[test]
    fn features_match_libm() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/shape_space");
        let mut field = ShapeFieldWeights::load(&dir.join("box_field.json")).unwrap();
        field.frequencies = (0..7)
            .map(|f| [0.3 + f as f64, -2.1 * f as f64, 9.0 - 1.7 * f as f64])
            .collect();
        let beta_hat = field.normalize_beta(&[1.1]);
        let mut out = vec![0.0; field.input_dim()];
        let mut worst: f64 = 0.0;
        for i in 0..500 {
            let t = i as f64 / 500.0;
            let xh = [2.0 * t - 1.0, (13.0 * t).sin(), (5.0 * t).cos()];
            let x: [f64; 3] = std::array::from_fn(|d| field.center[d] + xh[d] / field.scale);
            field.features(x, &beta_hat, &mut out);
            let nf = field.frequencies.len();
            for (f, b) in field.frequencies.iter().enumerate() {
                let xh: [f64; 3] = std::array::from_fn(|d| (x[d] - field.center[d]) * field.scale);
                let arg = std::f64::consts::PI * (b[0] * xh[0] + b[1] * xh[1] + b[2] * xh[2]);
                worst = worst
                    .max((out[3 + f] - arg.sin()).abs())
                    .max((out[3 + nf + f] - arg.cos()).abs());
            }
            assert_eq!(&out[3 + 2 * nf..], &beta_hat[..]);
        }
        eprintln!("features: worst difference from libm {worst:e}");
        assert!(worst < 1e-14, "features off by {worst:e}");
    }

    #[test]
    fn fast_elu_matches_expm1() {
        let mut worst: f64 = 0.0;
        let xs: Vec<f32> = (0..20_001).map(|i| -100.0 + i as f32 * 0.0105).collect();
        let mut ys = xs.clone();
        super::elu(&mut ys);
        for (&x, &y) in xs.iter().zip(&ys) {
            let exact = if x > 0.0 {
                x as f64
            } else {
                (x as f64).exp_m1()
            };
            // Absolute error against f32 rounding of values in [−1, 0] (the cancellation in
            // e^x − 1 near 0 costs relative, not absolute, accuracy).
            worst = worst.max((y as f64 - exact).abs() / exact.abs().max(1.0));
        }
        eprintln!("fast ELU: worst error {worst:e}");
        assert!(worst < 3e-7, "fast ELU off by {worst:e}");
    }
}
