//! A trained field as a linear subspace of one mesh: g evaluated at the mesh's vertices gives
//! the 3n × k matrix G; pinned rows are zeroed (pins live in the subspace, as for eigenmodes),
//! and G is replaced by an M-orthonormal basis of its span (the subspace is unchanged; the
//! reduced system is better conditioned than with raw network outputs).

use crate::error::{Error, Result};
use crate::subspace::DenseBasis;
use crate::subspace::pod::pod;
use faer::Mat;
use rayon::prelude::*;
use romflex_training::FieldWeights;

/// Points per parallel work item of the field evaluation.
const CHUNK: usize = 512;

/// g at every point (`points.len() × 3k`, row-major), evaluated in parallel.
pub fn evaluate_field(field: &FieldWeights, points: &[[f64; 3]]) -> Vec<f64> {
    points
        .par_chunks(CHUNK)
        .flat_map_iter(|c| field.evaluate(c))
        .collect()
}

/// G (3n × k): column i is basis function g_i at the points, row 3p + c its component c.
pub fn field_matrix(field: &FieldWeights, points: &[[f64; 3]]) -> Mat<f64> {
    let k = field.k;
    let g = evaluate_field(field, points);
    Mat::from_fn(3 * points.len(), k, |r, i| {
        g[(r / 3) * 3 * k + (r % 3) * k + i]
    })
}

/// The neural subspace of a mesh (`points` = its rest vertices, `dof_mass` its 3n lumped
/// masses): span of the field's k functions, pinned vertices fixed, M-orthonormal.
pub fn neural_basis(
    field: &FieldWeights,
    points: &[[f64; 3]],
    dof_mass: &[f64],
    pinned: Option<&[bool]>,
) -> Result<DenseBasis> {
    field.validate()?;
    let mut g = field_matrix(field, points);
    if let Some(p) = pinned {
        for (v, _) in p.iter().enumerate().filter(|(_, p)| **p) {
            for d in 0..3 {
                for i in 0..g.ncols() {
                    g[(3 * v + d, i)] = 0.0;
                }
            }
        }
    }
    if g.col_iter().any(|c| c.iter().any(|v| !v.is_finite())) {
        return Err(Error::param(
            "model",
            "the field evaluates to a non-finite value on this mesh",
        ));
    }
    // POD of G is an M-orthonormal basis of its span, and refuses a rank-deficient G.
    let orth = pod(&g, dof_mass, field.k).map_err(|e| {
        Error::param(
            "model",
            format!(
                "the field's {} basis functions are (nearly) dependent on this mesh ({e})",
                field.k
            ),
        )
    })?;
    Ok(orth.basis)
}
