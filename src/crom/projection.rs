//! The latent that best reproduces given displacements at a few vertices: Gauss–Newton on
//! ½ Σ_i w_i |u_{v_i}(q) − t_i|² with an Armijo backtracking line search (CROM's projection
//! back to the manifold). Used for the initial latent of a run (no encoder at run time) and to
//! read a full-space state into a CROM model.

use super::decoder::{LatentDecoder, add_normal_term};
use crate::error::{Error, Result};
use crate::linalg::dense::solve_spd;
use faer::Mat;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectionOptions {
    pub max_iters: usize,
    /// Stop when the step is below `tol` × (1 + ‖q‖).
    pub tol: f64,
}

impl Default for ProjectionOptions {
    fn default() -> Self {
        ProjectionOptions {
            max_iters: 10,
            tol: 1e-9,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Projection {
    pub q: Vec<f64>,
    pub iterations: usize,
    /// √(Σ w|u − t|² / Σ w|t|²) at the result (0 for zero targets met exactly).
    pub relative_residual: f64,
    pub converged: bool,
}

/// Weighted misfit ½ Σ w|u − t|² and, with `normal`, JᵀWJ and −JᵀW(u − t).
fn misfit(
    decoder: &dyn LatentDecoder,
    vertices: &[usize],
    weights: &[f64],
    targets: &[[f64; 3]],
    q: &[f64],
    normal: Option<(&mut Mat<f64>, &mut [f64])>,
) -> f64 {
    let r = q.len();
    let mut jac = vec![
        0.0;
        if normal.is_some() {
            3 * r * vertices.len()
        } else {
            0
        }
    ];
    let u = decoder.decode_many(vertices, q, normal.is_some().then_some(jac.as_mut_slice()));
    let error = |i: usize| -> [f64; 3] { std::array::from_fn(|c| u[i][c] - targets[i][c]) };
    let value = (0..vertices.len())
        .map(|i| 0.5 * weights[i] * error(i).iter().map(|e| e * e).sum::<f64>())
        .sum();
    if let Some((jtj, rhs)) = normal {
        jtj.fill(0.0);
        rhs.fill(0.0);
        for (i, &w) in weights.iter().enumerate() {
            let e = error(i);
            let residual = [-w * e[0], -w * e[1], -w * e[2]];
            add_normal_term(&jac[3 * r * i..3 * r * (i + 1)], w, residual, jtj, rhs);
        }
    }
    value
}

/// Gauss–Newton from `q0` toward the latent whose displacements at `vertices` best match
/// `targets` in the `weights` (e.g. masses) norm.
pub fn project(
    decoder: &dyn LatentDecoder,
    vertices: &[usize],
    weights: &[f64],
    targets: &[[f64; 3]],
    q0: &[f64],
    opts: ProjectionOptions,
) -> Result<Projection> {
    let r = decoder.latent_dim();
    if q0.len() != r || vertices.len() != weights.len() || vertices.len() != targets.len() {
        return Err(Error::param(
            "projection",
            format!(
                "{} vertices, {} weights, {} targets, a latent of {} for r = {r}",
                vertices.len(),
                weights.len(),
                targets.len(),
                q0.len()
            ),
        ));
    }
    if let Some(&v) = vertices.iter().find(|&&v| v >= decoder.num_vertices()) {
        return Err(Error::param(
            "projection",
            format!("vertex {v} is not in the decoder's mesh"),
        ));
    }
    if targets
        .iter()
        .flatten()
        .chain(weights)
        .any(|x| !x.is_finite())
    {
        return Err(Error::param(
            "projection",
            "targets and weights must be finite",
        ));
    }
    let scale: f64 = vertices
        .iter()
        .zip(weights)
        .zip(targets)
        .map(|((_, w), t)| w * t.iter().map(|x| x * x).sum::<f64>())
        .sum();
    let mut q = q0.to_vec();
    let mut jtj = Mat::<f64>::zeros(r, r);
    let mut rhs = vec![0.0; r];
    let mut value = misfit(
        decoder,
        vertices,
        weights,
        targets,
        &q,
        Some((&mut jtj, &mut rhs)),
    );
    let mut converged = false;
    let mut iterations = 0;
    while iterations < opts.max_iters {
        iterations += 1;
        let step = solve_spd(jtj.clone(), &rhs)?;
        let slope: f64 = -step.iter().zip(&rhs).map(|(a, b)| a * b).sum::<f64>();
        let norm_q = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        let norm_step = step.iter().map(|x| x * x).sum::<f64>().sqrt();
        if slope.is_nan() || slope >= 0.0 || norm_step <= opts.tol * (1.0 + norm_q) {
            converged = true;
            break;
        }
        let mut alpha = 1.0;
        let mut accepted = false;
        for _ in 0..30 {
            let trial: Vec<f64> = q.iter().zip(&step).map(|(a, s)| a + alpha * s).collect();
            let v = misfit(decoder, vertices, weights, targets, &trial, None);
            if v.is_finite() && v <= value + 1e-4 * alpha * slope {
                q = trial;
                accepted = true;
                break;
            }
            alpha *= 0.5;
        }
        if !accepted {
            // No decrease along a descent direction: q is a minimizer to roundoff.
            converged = true;
            break;
        }
        value = misfit(
            decoder,
            vertices,
            weights,
            targets,
            &q,
            Some((&mut jtj, &mut rhs)),
        );
        if alpha == 1.0 && norm_step <= opts.tol * (1.0 + norm_q) {
            converged = true;
            break;
        }
    }
    let relative_residual = if scale > 0.0 {
        (2.0 * value / scale).sqrt()
    } else {
        (2.0 * value).sqrt()
    };
    Ok(Projection {
        q,
        iterations,
        relative_residual,
        converged,
    })
}
