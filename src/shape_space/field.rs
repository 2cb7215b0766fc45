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

/// φ(X_p, β) for every point: `points.len() × m`, column 0 the constant 1.
pub fn evaluate(field: &ShapeFieldWeights, points: &[[f64; 3]], beta: &[f64]) -> Result<Mat<f64>> {
    field.validate().map_err(model_error)?;
    field.check_beta(beta).map_err(model_error)?;
    let beta_hat = field.normalize_beta(beta);
    let layers = Layers::new(field);
    let m = field.functions;
    let width = field.input_dim();
    let blocks: Vec<Mat<f32>> = points
        .par_chunks(BLOCK)
        .map(|chunk| {
            let mut row = vec![0.0; width];
            let mut h = Mat::<f32>::zeros(chunk.len(), width);
            for (p, &x) in chunk.iter().enumerate() {
                field.features(x, &beta_hat, &mut row);
                for j in 0..width {
                    h[(p, j)] = row[j] as f32;
                }
            }
            let last = layers.weights.len() - 1;
            for (l, (w, b)) in layers.weights.iter().zip(&layers.biases).enumerate() {
                let mut z = Mat::<f32>::zeros(chunk.len(), w.ncols());
                faer::linalg::matmul::matmul(
                    z.as_mut(),
                    faer::Accum::Replace,
                    h.as_ref(),
                    w.as_ref(),
                    1.0,
                    faer::Par::Seq,
                );
                let hidden = l < last;
                for o in 0..z.ncols() {
                    let col = z.col_mut(o).try_as_col_major_mut().expect("a fresh matrix");
                    let col = col.as_slice_mut();
                    col.iter_mut().for_each(|v| *v += b[o]);
                    if hidden {
                        activate(field.activation, col);
                    }
                }
                h = z;
            }
            h
        })
        .collect();
    let mut out = Mat::<f64>::zeros(points.len(), m);
    let mut at = 0;
    for block in &blocks {
        for p in 0..block.nrows() {
            out[(at + p, 0)] = 1.0;
            for j in 0..m - 1 {
                out[(at + p, j + 1)] = block[(p, j)] as f64;
            }
        }
        at += block.nrows();
    }
    if out.col_iter().any(|c| c.iter().any(|v| !v.is_finite())) {
        return Err(Error::param(
            "model",
            "the shape-space field evaluates to a non-finite value",
        ));
    }
    Ok(out)
}

/// σ applied in place in f32 (the f64 definition is [`romflex_training::Activation::apply`]).
fn activate(a: romflex_training::Activation, z: &mut [f32]) {
    match a {
        romflex_training::Activation::Elu => elu(z),
        romflex_training::Activation::Siren { omega0 } => {
            let w = omega0 as f32;
            z.iter_mut().for_each(|v| *v = (w * *v).sin());
        }
    }
}

/// ELU in place with a branch-free exponential that vectorizes (libm's `expm1f` is a call per
/// element and took most of the evaluation time). Written here: no maintained crate offers a
/// vectorizable f32 exp; this is the textbook range reduction e^x = 2^n e^r, |r| ≤ ln2/2, with
/// a degree-6 Taylor polynomial for e^r (relative error < 2e-7 on r's range, near f32's
/// 6e-8 rounding), for x ≥ −87 (below, e^x − 1 = −1 in f32).
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
fn elu(z: &mut [f32]) {
    for v in z.iter_mut() {
        // clamp keeps a NaN a NaN, which the evaluator then reports.
        let x = v.clamp(-87.0, 0.0);
        let n = (x * std::f32::consts::LOG2_E).round();
        let r = x - n * std::f32::consts::LN_2;
        let p = 1.0
            + r * (1.0
                + r * (0.5
                    + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
        let scale = f32::from_bits(((n as i32 + 127) as u32) << 23);
        let e = p * scale - 1.0;
        *v = if *v > 0.0 { *v } else { e };
    }
}

fn model_error(e: romflex_training::Error) -> Error {
    Error::param("model", e.to_string())
}

#[cfg(test)]
mod tests {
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
