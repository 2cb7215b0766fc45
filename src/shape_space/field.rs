//! Evaluating a trained shape-space field φ(·, β) at many points: row blocks of points in
//! parallel, each block's input features built a frequency at a time over all its points (the
//! sines and cosines as vectors, [`fast_math`]), then each layer one dense product (faer) and
//! a fused bias + activation pass. The layers run in f32, the precision the field was trained
//! in: twice the product speed of f64 and a cheaper exponential in ELU. At 50k vertices and 16
//! functions this is a few tens of milliseconds (the products are ~3/4 of it, near the cores'
//! peak), where an eigensolve of the same mesh takes seconds.

use super::fast_math;
use crate::error::{Error, Result};
use faer::Mat;
use rayon::prelude::*;
use romflex_training::ShapeFieldWeights;

/// Rows per product (points times tangent streams): enough for the products to run at full
/// speed, few enough that a layer's input and output stay in L2 (2048 had spilled to L3).
const ROWS: usize = 512;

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
    // Points per block: the rows of one product (points × streams) near ROWS, so that a
    // layer's output (ROWS × its width, f32) and its input stay in a core's L2 cache.
    let block = (ROWS / streams).max(1);
    let widest = layers.weights.iter().map(|w| w.ncols()).max().unwrap_or(0);
    let blocks: Vec<Vec<f32>> = points
        .par_chunks(block)
        .map_init(
            || Scratch::new(streams * block, width, widest),
            |scratch, chunk| {
                run_block(field, &layers, &beta_hat, chunk, streams, scratch);
                // The last layer's outputs, column-major (`streams · c` rows × (m − 1)).
                scratch.current[..streams * chunk.len() * (m - 1)].to_vec()
            },
        )
        .collect();
    if !blocks.par_iter().all(|b| b.iter().all(|v| v.is_finite())) {
        return Err(Error::param(
            "model",
            "the shape-space field evaluates to a non-finite value",
        ));
    }
    // One output matrix per stream (values, then ∂/∂X_d), filled column by column in
    // parallel: each function's values are contiguous in the blocks and in the matrix.
    let n = points.len();
    let gather = |stream: usize| {
        let mut out = Mat::<f64>::zeros(n, m);
        out.as_mut()
            .par_col_iter_mut()
            .enumerate()
            .for_each(|(j, col)| {
                let col = col
                    .try_as_col_major_mut()
                    .expect("an owned matrix")
                    .as_slice_mut();
                if j == 0 {
                    // The constant function: 1, with gradient 0.
                    col.fill(if stream == 0 { 1.0 } else { 0.0 });
                    return;
                }
                let mut at = 0;
                for (chunk, block) in points.chunks(block).zip(&blocks) {
                    let c = chunk.len();
                    let src = &block[((j - 1) * streams + stream) * c..][..c];
                    for (d, &v) in col[at..at + c].iter_mut().zip(src) {
                        *d = v as f64;
                    }
                    at += c;
                }
            });
        out
    };
    let values = gather(0);
    let grads = tangents.then(|| std::array::from_fn(|d| gather(d + 1)));
    Ok((values, grads))
}

/// One worker's buffers, reused from block to block: fresh ones per block had cost page
/// faults and zeroing (megabytes per evaluation).
struct Scratch {
    input: Vec<f32>,
    current: Vec<f32>,
    next: Vec<f32>,
    /// A block's normalized coordinates x̂_d (column d), and one frequency's arguments.
    xh: [Vec<f64>; 3],
    args: Vec<f64>,
}

impl Scratch {
    fn new(rows: usize, width: usize, widest: usize) -> Self {
        Scratch {
            input: vec![0.0; rows * width],
            current: vec![0.0; rows * widest],
            next: vec![0.0; rows * widest],
            xh: std::array::from_fn(|_| vec![0.0; rows]),
            args: vec![0.0; rows],
        }
    }
}

/// The network on one block of points, leaving the last layer's outputs in
/// `scratch.current` (column-major, `streams · chunk.len()` rows).
fn run_block(
    field: &ShapeFieldWeights,
    layers: &Layers,
    beta_hat: &[f64],
    chunk: &[[f64; 3]],
    streams: usize,
    scratch: &mut Scratch,
) {
    let c = chunk.len();
    let width = field.input_dim();
    let rows = streams * c;
    write_inputs(field, beta_hat, chunk, streams, scratch);
    let Scratch {
        input,
        current,
        next,
        ..
    } = scratch;
    let last = layers.weights.len() - 1;
    for (l, (w, b)) in layers.weights.iter().zip(&layers.biases).enumerate() {
        let lhs = if l == 0 {
            faer::MatRef::from_column_major_slice(&input[..rows * width], rows, width)
        } else {
            faer::MatRef::from_column_major_slice(&current[..rows * w.nrows()], rows, w.nrows())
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
            if l < last {
                activate(field.activation, bias, value, tangent);
            } else {
                value.iter_mut().for_each(|v| *v += bias);
            }
        }
        std::mem::swap(current, next);
    }
}

/// The first layer's input for a block, column-major (`streams · c` rows × input width): the
/// features of [`ShapeFieldWeights::features`] (x̂, sin and cos of π b_f·x̂, β̂) on the first c
/// rows and, with tangents, their X-derivatives of [`ShapeFieldWeights::feature_tangents`] on
/// the next 3c. Computed a frequency at a time over all points, so that the sines and
/// cosines run as vectors.
fn write_inputs(
    field: &ShapeFieldWeights,
    beta_hat: &[f64],
    chunk: &[[f64; 3]],
    streams: usize,
    scratch: &mut Scratch,
) {
    let c = chunk.len();
    let rows = streams * c;
    let nf = field.frequencies.len();
    let Scratch {
        input, xh, args, ..
    } = scratch;
    let mut columns = input[..rows * field.input_dim()].chunks_exact_mut(rows);
    for d in 0..3 {
        for (h, x) in xh[d][..c].iter_mut().zip(chunk) {
            *h = (x[d] - field.center[d]) * field.scale;
        }
        let col = columns.next().expect("three coordinate columns");
        for (v, &h) in col[..c].iter_mut().zip(&xh[d][..c]) {
            *v = h as f32;
        }
        for (e, t) in col[c..].chunks_exact_mut(c).enumerate() {
            t.fill(if e == d { field.scale as f32 } else { 0.0 });
        }
    }
    let pi = std::f64::consts::PI;
    for (f, b) in field.frequencies.iter().enumerate() {
        let args = &mut args[..c];
        for (p, a) in args.iter_mut().enumerate() {
            *a = pi * (b[0] * xh[0][p] + b[1] * xh[1][p] + b[2] * xh[2][p]);
        }
        let (head, tail) = input.split_at_mut((3 + nf + f) * rows);
        let sin = &mut head[(3 + f) * rows..(4 + f) * rows];
        let cos = &mut tail[..rows];
        fast_math::sin_cos(args, &mut sin[..c], &mut cos[..c]);
        for d in 0..streams - 1 {
            // ∂/∂X_d of sin(π b·x̂) and cos(π b·x̂), x̂ = (X − center)·scale.
            let da = (pi * b[d] * field.scale) as f32;
            let at = (d + 1) * c;
            for p in 0..c {
                let (s, co) = (sin[p], cos[p]);
                sin[at + p] = da * co;
                cos[at + p] = -da * s;
            }
        }
    }
    let beta_columns = input[(3 + 2 * nf) * rows..].chunks_exact_mut(rows);
    for (col, &b) in beta_columns.zip(beta_hat) {
        col[..c].fill(b as f32);
        col[c..].fill(0.0);
    }
}

/// σ(z + bias) applied in place in f32 to the values, and its derivative σ'(z + bias) to each
/// tangent stream (`tangent` holds whole multiples of `value.len()`, possibly none; the f64
/// definition is [`romflex_training::Activation::apply`]).
fn activate(a: romflex_training::Activation, bias: f32, value: &mut [f32], tangent: &mut [f32]) {
    let c = value.len();
    match a {
        romflex_training::Activation::Elu => {
            fast_math::elu(value, bias);
            // σ'(z) from σ(z): 1 where σ(z) > 0, σ(z) + 1 = e^z where σ(z) ≤ 0 (so z ≤ 0);
            // min(σ + 1, 1) is both, without a mask.
            for t in tangent.chunks_exact_mut(c) {
                for (t, &e) in t.iter_mut().zip(value.iter()) {
                    *t *= (e + 1.0).min(1.0);
                }
            }
        }
        romflex_training::Activation::Siren { omega0 } => {
            value.iter_mut().for_each(|v| *v += bias);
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

    /// The evaluator's input block (f32 sin_cos, column-major, tangent rows) against the f64
    /// reference features and their tangents that training uses, relative to each entry's
    /// size (f32 rounding is ~6e-8; the partial block checks the layout's row count).
    #[test]
    fn input_block_matches_reference_features() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/shape_space");
        let field = ShapeFieldWeights::load(&dir.join("box_field.json")).unwrap();
        let beta_hat = field.normalize_beta(&[1.1]);
        let width = field.input_dim();
        let chunk: Vec<[f64; 3]> = (0..37)
            .map(|i| {
                let t = i as f64 / 37.0;
                let xh = [2.0 * t - 1.0, (13.0 * t).sin(), (5.0 * t).cos()];
                std::array::from_fn(|d| field.center[d] + xh[d] / field.scale)
            })
            .collect();
        let (c, streams) = (chunk.len(), 4);
        let mut scratch = Scratch::new(streams * 64, width, 8);
        write_inputs(&field, &beta_hat, &chunk, streams, &mut scratch);
        let (mut row, mut seeds) = (vec![0.0; width], vec![0.0; 3 * width]);
        let mut worst: f64 = 0.0;
        for (p, &x) in chunk.iter().enumerate() {
            field.features(x, &beta_hat, &mut row);
            field.feature_tangents(&row, &mut seeds);
            for j in 0..width {
                let at = |stream: usize| scratch.input[j * streams * c + stream * c + p] as f64;
                let mut err = |got: f64, want: f64| {
                    worst = worst.max((got - want).abs() / want.abs().max(1.0));
                };
                err(at(0), row[j]);
                for d in 0..3 {
                    err(at(d + 1), seeds[d * width + j]);
                }
            }
        }
        eprintln!("input block: worst relative difference {worst:e}");
        assert!(worst < 3e-7, "input block off by {worst:e}");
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
}
