//! A shape-space field's functions on one mesh, as skinning eigenmodes without an eigensolve:
//! a Rayleigh–Ritz step in their span with the mesh's own operators (H_w, the sum of the linear
//! stiffness's diagonal blocks, and the lumped mass), and the comparison with the FEM
//! eigensolver on the same mesh: eigenvalue errors and subspace angles.

use super::field::evaluate;
use crate::error::{Error, Result};
use crate::fem::{ElementGeometry, MassKind, MaterialField, mass, stiffness_block_traces};
use crate::linalg::dense::ritz_pairs;
use crate::linalg::{DofMap, Pattern};
use crate::mesh::TetMesh;
use crate::subspace::modes::{ModeKind, ModeOptions, Modes, compute_modes};
use faer::Mat;
use romflex_training::ShapeFieldWeights;
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;

/// The field's functions on a mesh as Ritz pairs of (H_w, M).
pub struct FieldModes {
    pub modes: Modes,
    /// Seconds evaluating φ at the vertices.
    pub evaluate_s: f64,
    /// Seconds of the operators' assembly and the m × m Ritz step.
    pub ritz_s: f64,
    /// Per pair ‖H_w v − σ M v‖ / (‖H_w v‖ + σ‖M v‖): how far each is from a mesh eigenpair.
    pub residuals: Vec<f64>,
}

/// Evaluates `field` at β on the mesh's vertices and takes the Ritz pairs in its span.
pub fn field_modes(
    field: &ShapeFieldWeights,
    mesh: &TetMesh,
    materials: &MaterialField,
    beta: &[f64],
) -> Result<FieldModes> {
    let t0 = Instant::now();
    let w = evaluate(field, &mesh.vertices, beta)?;
    let evaluate_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let n = mesh.num_vertices();
    let geom = Arc::new(ElementGeometry::new(mesh)?);
    let masses = mass::lumped_vertex_masses(mesh, &geom, &materials.density());
    let pattern = Pattern::new(&mesh.tets, DofMap::all_free(n));
    let hw = stiffness_block_traces(mesh, geom, materials.lame(), &pattern);
    let m = w.ncols();
    let mut hw_w = Mat::<f64>::zeros(n, m);
    faer::sparse::linalg::matmul::sparse_dense_matmul(
        hw_w.as_mut(),
        faer::Accum::Replace,
        hw.as_ref(),
        w.as_ref(),
        1.0,
        faer::Par::rayon(0),
    );
    let mw = Mat::<f64>::from_fn(n, m, |i, j| masses[i] * w[(i, j)]);
    let a = w.transpose() * &hw_w;
    let b = w.transpose() * &mw;
    let (t, values) = ritz_pairs(a.as_ref(), b.as_ref(), 1e-10).ok_or_else(|| {
        Error::param("model", "the field's functions are not finite on this mesh")
    })?;
    if t.ncols() < m {
        return Err(Error::param(
            "model",
            format!(
                "{} of the field's {m} functions are (nearly) dependent on this mesh",
                m - t.ncols()
            ),
        ));
    }
    let vectors = &w * &t;
    let hv = &hw_w * &t;
    let mv = &mw * &t;
    let residuals = (0..m)
        .map(|j| {
            let (mut r, mut a, mut b) = (0.0, 0.0, 0.0);
            for i in 0..n {
                r += (hv[(i, j)] - values[j] * mv[(i, j)]).powi(2);
                a += hv[(i, j)].powi(2);
                b += mv[(i, j)].powi(2);
            }
            r.sqrt() / (a.sqrt() + values[j].abs() * b.sqrt()).max(f64::MIN_POSITIVE)
        })
        .collect::<Vec<_>>();
    let all: Vec<u32> = (0..n as u32).collect();
    let modes = Modes::from_stored(
        ModeKind::Skinning,
        values,
        vectors,
        residuals.clone(),
        0.0,
        &all,
        n,
    );
    Ok(FieldModes {
        modes,
        evaluate_s,
        ritz_s: t1.elapsed().as_secs_f64(),
        residuals,
    })
}

/// The field's Ritz pairs in the continuum: Rayleigh–Ritz in its span with the Gram matrices
/// of a cubature of the shape itself (no mesh), gradients by central differences of the
/// evaluator (step `1e-4` × the cubature's extent; the network is f32, so this is accurate to
/// ~1e-4 relative, ample beside the field's own errors), unit mass and stiffness weights (the
/// Laplacian). For comparison with analytic eigenvalues, which a mesh would blur by its
/// discretization error. Returns the values ascending and
/// the coefficients T (m × m, column t: the combination of the field's functions that is Ritz
/// function t, mass-orthonormal).
pub fn continuous_ritz(
    field: &ShapeFieldWeights,
    cubature: &super::Cubature,
    beta: &[f64],
) -> Result<(Vec<f64>, Mat<f64>)> {
    let pts = &cubature.points;
    let n = pts.len();
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in pts {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    let h = 1e-4
        * (0..3)
            .map(|d| hi[d] - lo[d])
            .fold(0.0, f64::max)
            .max(f64::MIN_POSITIVE);
    let phi = evaluate(field, pts, beta)?;
    let m = phi.ncols();
    let mut gk = Mat::<f64>::zeros(m, m);
    for d in 0..3 {
        let shifted = |s: f64| -> Vec<[f64; 3]> {
            pts.iter()
                .map(|p| {
                    let mut q = *p;
                    q[d] += s;
                    q
                })
                .collect()
        };
        let plus = evaluate(field, &shifted(h), beta)?;
        let minus = evaluate(field, &shifted(-h), beta)?;
        let grad = Mat::<f64>::from_fn(n, m, |i, j| (plus[(i, j)] - minus[(i, j)]) / (2.0 * h));
        let weighted = Mat::<f64>::from_fn(n, m, |i, j| cubature.weights[i] * grad[(i, j)]);
        gk += grad.transpose() * &weighted;
    }
    let weighted = Mat::<f64>::from_fn(n, m, |i, j| cubature.weights[i] * phi[(i, j)]);
    let gm = phi.transpose() * &weighted;
    let (t, values) = ritz_pairs(gk.as_ref(), gm.as_ref(), 1e-10).ok_or_else(|| {
        Error::param(
            "model",
            "the field's functions are not finite on this cubature",
        )
    })?;
    if t.ncols() < m {
        return Err(Error::param(
            "model",
            "the field's functions are (nearly) dependent on this cubature",
        ));
    }
    Ok((values, t))
}

/// FEM eigenvalues closer than this (relative) are one (near-)degenerate eigenspace: their
/// individual vectors are not defined, only the space.
pub const DEGENERATE_GAP: f64 = 0.02;

/// A (near-)degenerate group of eigenvalues and the largest principal angle between the FEM's
/// eigenspace and the field's Ritz space of the same indices. A group that continues past the
/// field's m functions has no angle (None): its FEM space is larger than what the field spans.
#[derive(Debug, Clone, Serialize)]
pub struct EigenGroup {
    pub first: usize,
    pub last: usize,
    pub angle_deg: Option<f64>,
}

/// The field against the FEM eigensolver on one mesh.
#[derive(Debug, Clone, Serialize)]
pub struct SpectrumComparison {
    pub beta: Vec<f64>,
    pub vertices: usize,
    pub fem: Vec<f64>,
    pub field: Vec<f64>,
    /// (field − FEM) / FEM per mode (0 for the constant).
    pub relative_error: Vec<f64>,
    pub groups: Vec<EigenGroup>,
    /// The eigensolve (assembly included).
    pub fem_s: f64,
    /// Evaluating the field and its Ritz step.
    pub field_s: f64,
}

/// Compares the field's `count` lowest Ritz pairs (taken in the span of all its functions; a
/// field trained with a few more functions than are used keeps its top used ones accurate, as
/// guard vectors do in block eigensolvers) with the `count` smallest FEM skinning eigenpairs
/// (free body, lumped mass) of the same mesh. Two more FEM pairs are computed to see whether
/// the last group continues past `count`.
pub fn compare_with_fem(
    field: &ShapeFieldWeights,
    mesh: &TetMesh,
    materials: &MaterialField,
    beta: &[f64],
    count: usize,
) -> Result<SpectrumComparison> {
    if count == 0 || count > field.functions {
        return Err(Error::param(
            "count",
            format!("compare 1 to {} functions, not {count}", field.functions),
        ));
    }
    let fm = field_modes(field, mesh, materials, beta)?;
    let m = count;
    let t = Instant::now();
    let fem = compute_modes(
        mesh,
        materials,
        &ModeOptions {
            kind: ModeKind::Skinning,
            count: (m + 2).min(mesh.num_vertices()),
            pinned: None,
            rig: None,
            mass: MassKind::Lumped,
        },
    )?;
    let fem_s = t.elapsed().as_secs_f64();
    let geom = ElementGeometry::new(mesh)?;
    let masses = mass::lumped_vertex_masses(mesh, &geom, &materials.density());
    let lam = &fem.pairs.values;
    let mu = &fm.modes.pairs.values;
    let top = lam.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
    let relative_error = (0..m)
        .map(|i| {
            if lam[i].abs() <= 1e-9 * top {
                0.0
            } else {
                (mu[i] - lam[i]) / lam[i]
            }
        })
        .collect();
    let mut groups = Vec::new();
    let mut first = 0;
    for i in 0..m {
        let next_apart = lam
            .get(i + 1)
            .is_none_or(|&next| next - lam[i] > DEGENERATE_GAP * next.abs());
        if next_apart || i + 1 == m {
            groups.push(EigenGroup {
                first,
                last: i,
                angle_deg: next_apart
                    .then(|| {
                        largest_angle(
                            &fem.pairs.vectors,
                            &fm.modes.pairs.vectors,
                            &masses,
                            first,
                            i,
                        )
                    })
                    .transpose()?,
            });
            first = i + 1;
        }
    }
    Ok(SpectrumComparison {
        beta: beta.to_vec(),
        vertices: mesh.num_vertices(),
        fem: lam[..m].to_vec(),
        field: mu[..m].to_vec(),
        relative_error,
        groups,
        fem_s,
        field_s: fm.evaluate_s + fm.ritz_s,
    })
}

/// The largest principal angle (degrees) between columns first..=last of `u` and of `v` in
/// the inner product of the diagonal `mass`; each set is M-orthonormalized first.
fn largest_angle(
    u: &Mat<f64>,
    v: &Mat<f64>,
    mass: &[f64],
    first: usize,
    last: usize,
) -> Result<f64> {
    let k = last - first + 1;
    let orth = |x: &Mat<f64>| -> Result<Mat<f64>> {
        let block = Mat::from_fn(x.nrows(), k, |i, j| x[(i, first + j)] * mass[i].sqrt());
        crate::linalg::dense::orthonormal_range(&block, 1e-12)
            .filter(|q| q.ncols() == k)
            .ok_or_else(|| Error::Solver("subspace angle: dependent vectors".into()))
    };
    let (qu, qv) = (orth(u)?, orth(v)?);
    let c = qu.transpose() * &qv;
    let svd = c
        .svd()
        .map_err(|_| Error::Solver("subspace angle: SVD failed".into()))?;
    let s = svd.S();
    let smallest = (0..k).map(|i| s[i]).fold(f64::INFINITY, f64::min);
    Ok(smallest.clamp(0.0, 1.0).acos().to_degrees())
}
