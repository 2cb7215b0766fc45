//! A shape-space field's functions on one mesh, as skinning eigenmodes without an eigensolve:
//! a Rayleigh–Ritz step in their span with the mesh's own operators (H_w, the sum of the linear
//! stiffness's diagonal blocks, and the lumped mass), and the comparison with the FEM
//! eigensolver on the same mesh: eigenvalue errors and subspace angles.

use super::field::{evaluate, evaluate_with_gradients};
use crate::error::{Error, Result};
use crate::fem::{ElementGeometry, MassKind, MaterialField, mass, stiffness_block_traces};
use crate::linalg::dense::ritz_pairs;
use crate::linalg::{DofMap, Pattern, SparseCholesky};
use crate::mesh::TetMesh;
use crate::subspace::modes::{ModeKind, ModeOptions, Modes, compute_modes};
use faer::Mat;
use romflex_training::ShapeFieldWeights;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Instant;

/// How the field's functions become functions on a mesh (P1: one value per vertex).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transfer {
    /// The field's values at the vertices (P1 interpolation): one evaluation at the n vertices.
    #[default]
    Nodal,
    /// The P1 functions closest to the field in the energy norm a(·,·) + α m(·,·) of H_w and
    /// the lumped mass (the elliptic, or Ritz, projection): ∇φ at each tet's centroid, one
    /// sparse Cholesky of H_w + αM and a solve per function. On a mesh with slivers the
    /// interpolant's gradients are far from the field's (a flat tet turns small value errors
    /// into large gradients), which inflates every Rayleigh quotient; the projection's gradients
    /// are the best fit the mesh allows.
    Projection,
}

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

/// Carries `field` at β onto the mesh (`transfer`) and takes the Ritz pairs in its span.
pub fn field_modes(
    field: &ShapeFieldWeights,
    mesh: &TetMesh,
    materials: &MaterialField,
    beta: &[f64],
    transfer: Transfer,
) -> Result<FieldModes> {
    let t0 = Instant::now();
    let n = mesh.num_vertices();
    let geom = Arc::new(ElementGeometry::new(mesh)?);
    let masses = mass::lumped_vertex_masses(mesh, &geom, &materials.density());
    let pattern = Pattern::new(&mesh.tets, DofMap::all_free(n));
    let hw = stiffness_block_traces(mesh, geom.clone(), materials.lame(), &pattern);
    let w = match transfer {
        Transfer::Nodal => evaluate(field, &mesh.vertices, beta)?,
        Transfer::Projection => project(field, mesh, &geom, materials, &hw, &masses, beta)?,
    };
    let evaluate_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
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

/// The elliptic projection of the field's functions onto the mesh's P1 space: U minimizing
/// a(u − φ) + α‖u − φ‖²_M per function, i.e. (H_w + αM) U = B with
/// B_a = Σ_t w_t ∇N_a·∇φ(c_t) + α m_a φ(X_a) (w_t = V_t (4μ + λ)_t, M the lumped mass, ∇φ at
/// the tet's centroid c_t:
/// measured on the knight, a 4-point rule changes the Ritz values by < 0.1 %, the mean of the
/// corners' gradients costs 1–2 % more error). α is the largest Rayleigh quotient of the
/// field's functions on the mesh, the top of the band they resolve: there the energy and mass
/// terms weigh alike (on the knight, 0.01 α or 100 α leave 0.3–1 % more error).
fn project(
    field: &ShapeFieldWeights,
    mesh: &TetMesh,
    geom: &ElementGeometry,
    materials: &MaterialField,
    hw: &faer::sparse::SparseColMat<usize, f64>,
    masses: &[f64],
    beta: &[f64],
) -> Result<Mat<f64>> {
    let nodal = evaluate(field, &mesh.vertices, beta)?;
    let centroids: Vec<[f64; 3]> = (0..mesh.num_tets())
        .map(|t| {
            let c = mesh.tet_corners(t);
            std::array::from_fn(|d| 0.25 * (c[0][d] + c[1][d] + c[2][d] + c[3][d]))
        })
        .collect();
    let (_, grads) = evaluate_with_gradients(field, &centroids, beta)?;
    let m = nodal.ncols();
    let weights: Vec<f64> = (geom.volume.iter().zip(materials.lame()))
        .map(|(v, l)| v * l.block_trace_weight())
        .collect();
    let alpha = (1..m)
        .map(|j| {
            let energy: f64 = (0..mesh.num_tets())
                .map(|t| weights[t] * (0..3).map(|d| grads[d][(t, j)].powi(2)).sum::<f64>())
                .sum();
            let mass: f64 = (0..nodal.nrows())
                .map(|i| masses[i] * nodal[(i, j)].powi(2))
                .sum();
            energy / mass.max(f64::MIN_POSITIVE)
        })
        .fold(0.0f64, f64::max);
    if !(alpha.is_finite() && alpha > 0.0) {
        return Err(Error::param(
            "model",
            "the field's functions are constant on this mesh: nothing to project",
        ));
    }
    project_onto_p1(mesh, geom, &weights, hw, masses, &nodal, &grads, alpha)
}

/// Solves (H_w + αM) U = B for the load B_a = Σ_t w_t ∇N_a·g_t + α m_a v_a of per-tet
/// gradients g (one matrix per direction, tets × m) and nodal values v (vertices × m), `hw` the
/// operator of the per-tet weights w. A P1 function (v its values, g its gradients) is its own
/// projection.
#[allow(clippy::too_many_arguments)]
fn project_onto_p1(
    mesh: &TetMesh,
    geom: &ElementGeometry,
    weights: &[f64],
    hw: &faer::sparse::SparseColMat<usize, f64>,
    masses: &[f64],
    nodal: &Mat<f64>,
    grads: &[Mat<f64>; 3],
    alpha: f64,
) -> Result<Mat<f64>> {
    let m = nodal.ncols();
    let mut rhs = Mat::<f64>::from_fn(nodal.nrows(), m, |i, j| alpha * masses[i] * nodal[(i, j)]);
    // Sequential scatter: a fixed summation order (thread-independent results), O(tets · m).
    for (t, tet) in mesh.tets.iter().enumerate() {
        for (a, &v) in tet.iter().enumerate() {
            let dn = geom.grads[t][a];
            for j in 0..m {
                let flux: f64 = (0..3).map(|d| dn[d] * grads[d][(t, j)]).sum();
                rhs[(v as usize, j)] += weights[t] * flux;
            }
        }
    }
    let mut system = hw.clone();
    let shift: Vec<f64> = masses.iter().map(|&x| alpha * x).collect();
    crate::linalg::assembly::add_to_diagonal(&mut system, &shift);
    let mut chol = SparseCholesky::analyse(system.as_ref())?;
    chol.factor(system.as_ref())?;
    chol.solve_columns_in_place(rhs.as_mut())?;
    Ok(rhs)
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

/// The FEM skinning eigenpairs of a mesh (free body, lumped mass) that field spectra are
/// compared with, computed once for any number of comparisons.
pub struct FemSpectrum {
    /// `count` + 2 pairs: the two extra ones tell whether the last group continues past `count`.
    pub modes: Modes,
    pub count: usize,
    /// The lumped vertex masses (the inner product of the subspace angles).
    pub masses: Vec<f64>,
    /// The eigensolve (assembly included).
    pub seconds: f64,
}

/// The `count` smallest FEM skinning eigenpairs of the mesh, and two more.
pub fn fem_spectrum(
    mesh: &TetMesh,
    materials: &MaterialField,
    count: usize,
) -> Result<FemSpectrum> {
    let t = Instant::now();
    let modes = compute_modes(
        mesh,
        materials,
        &ModeOptions {
            kind: ModeKind::Skinning,
            count: (count + 2).min(mesh.num_vertices()),
            pinned: None,
            rig: None,
            mass: MassKind::Lumped,
        },
    )?;
    let seconds = t.elapsed().as_secs_f64();
    let geom = ElementGeometry::new(mesh)?;
    let masses = mass::lumped_vertex_masses(mesh, &geom, &materials.density());
    Ok(FemSpectrum {
        modes,
        count,
        masses,
        seconds,
    })
}

/// Compares the field's `count` lowest Ritz pairs (taken in the span of all its functions; a
/// field trained with a few more functions than are used keeps its top used ones accurate, as
/// guard vectors do in block eigensolvers) with the `count` smallest FEM skinning eigenpairs
/// (free body, lumped mass) of the same mesh.
pub fn compare_with_fem(
    field: &ShapeFieldWeights,
    mesh: &TetMesh,
    materials: &MaterialField,
    beta: &[f64],
    count: usize,
    transfer: Transfer,
) -> Result<SpectrumComparison> {
    check_count(field, count)?;
    let fem = fem_spectrum(mesh, materials, count)?;
    compare(
        &field_modes(field, mesh, materials, beta, transfer)?,
        &fem,
        beta,
    )
}

fn check_count(field: &ShapeFieldWeights, count: usize) -> Result<()> {
    if count == 0 || count > field.functions {
        return Err(Error::param(
            "count",
            format!("compare 1 to {} functions, not {count}", field.functions),
        ));
    }
    Ok(())
}

/// The field's Ritz pairs `fm` (of the member β) against the FEM spectrum of the same mesh:
/// relative eigenvalue errors and the largest angle per (near-)degenerate group.
pub fn compare(fm: &FieldModes, fem: &FemSpectrum, beta: &[f64]) -> Result<SpectrumComparison> {
    let m = fem.count;
    if m == 0 || m > fm.modes.pairs.values.len() {
        return Err(Error::param(
            "count",
            format!(
                "compare 1 to {} functions, not {m}",
                fm.modes.pairs.values.len()
            ),
        ));
    }
    let lam = &fem.modes.pairs.values;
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
                            &fem.modes.pairs.vectors,
                            &fm.modes.pairs.vectors,
                            &fem.masses,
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
        vertices: fem.masses.len(),
        fem: lam[..m].to_vec(),
        field: mu[..m].to_vec(),
        relative_error,
        groups,
        fem_s: fem.seconds,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::Material;

    /// The projection's load and operator agree: a P1 function (its nodal values and per-tet
    /// gradients) comes back unchanged, on a sheared, graded mesh with a stiffness contrast, so
    /// the per-tet weights (4μ + λ)V must be H_w's own.
    #[test]
    fn a_p1_function_is_its_own_projection() {
        let mut mesh = crate::mesh::generate::box_mesh([1.0, 0.5, 0.3], [6, 3, 2]).unwrap();
        for v in &mut mesh.vertices {
            v[0] += 0.3 * v[1] + 0.2 * v[0] * v[0];
        }
        let n = mesh.num_vertices();
        let soft = Material {
            youngs: 1e5,
            poisson: 0.3,
            density: 1000.0,
        };
        let stiff = Material {
            youngs: 1e9,
            poisson: 0.45,
            density: 3000.0,
        };
        let materials = MaterialField {
            materials: (0..mesh.num_tets())
                .map(|t| if t % 3 == 0 { stiff } else { soft })
                .collect(),
        };
        let geom = ElementGeometry::new(&mesh).unwrap();
        let masses = mass::lumped_vertex_masses(&mesh, &geom, &materials.density());
        let pattern = Pattern::new(&mesh.tets, DofMap::all_free(n));
        let hw = stiffness_block_traces(&mesh, Arc::new(geom.clone()), materials.lame(), &pattern);
        let weights: Vec<f64> = (geom.volume.iter().zip(materials.lame()))
            .map(|(v, l)| v * l.block_trace_weight())
            .collect();
        let m = 3;
        let u = Mat::<f64>::from_fn(n, m, |i, j| {
            let x = mesh.vertices[i];
            ((j + 1) as f64 * x[0] + x[1] * x[2]).sin() + 0.1 * j as f64
        });
        let grads: [Mat<f64>; 3] = std::array::from_fn(|d| {
            Mat::<f64>::from_fn(mesh.num_tets(), m, |t, j| {
                (0..4)
                    .map(|a| geom.grads[t][a][d] * u[(mesh.tets[t][a] as usize, j)])
                    .sum()
            })
        });
        // α relative to the operator's own scale (its mean diagonal over the mean mass, the top
        // of the spectrum): from near its bottom to its top.
        let diagonal: f64 = (0..n).map(|i| hw.get(i, i).copied().unwrap_or(0.0)).sum();
        let scale = diagonal / masses.iter().sum::<f64>();
        for alpha in [1e-4 * scale, 1e-2 * scale, scale] {
            let back =
                project_onto_p1(&mesh, &geom, &weights, &hw, &masses, &u, &grads, alpha).unwrap();
            let err = (&back - &u).norm_max() / u.norm_max();
            eprintln!("alpha {alpha:e}: P1 function projected back to {err:e}");
            assert!(err < 1e-11, "alpha {alpha:e}: {err:e}");
        }
    }
}
