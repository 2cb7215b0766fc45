//! Mesh validation on load. Real meshes (TetGen, TetWild) contain slivers, which are legal;
//! what is rejected is what would make FEM wrong: bad indices, non-finite coordinates,
//! zero-volume or inverted tets.

use super::{TetMesh, connected_components};
use crate::error::{Error, Location, Result};

#[derive(Debug, Clone, Copy, Default)]
pub struct ValidationOptions {
    /// Flip inverted tets (with a warning) instead of rejecting the mesh.
    pub reorient: bool,
}

/// What validation changed or noticed; warnings are for the user, not errors.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ValidationReport {
    pub flipped_tets: usize,
    pub removed_vertices: usize,
    pub components: usize,
    pub warnings: Vec<String>,
}

/// A tet whose |volume| is below this fraction of (longest edge)³ counts as degenerate. A 0.5°
/// sliver has a ratio around 1e-3; 1e-12 only catches tets that are flat to rounding.
const DEGENERATE_RATIO: f64 = 1e-12;

/// Checks and repairs a mesh in place; see the module docs for what is an error.
pub fn validate(mesh: &mut TetMesh, opts: ValidationOptions) -> Result<ValidationReport> {
    validate_located(mesh, opts, None)
}

/// [`validate`], with the file location of each tet for error messages.
pub fn validate_located(
    mesh: &mut TetMesh,
    opts: ValidationOptions,
    locations: Option<&[Location]>,
) -> Result<ValidationReport> {
    let at = |t: usize| {
        locations
            .and_then(|l| l.get(t))
            .map(|l| format!(" ({l})"))
            .unwrap_or_default()
    };
    let mut report = ValidationReport::default();
    if mesh.tets.is_empty() {
        return Err(Error::mesh("the mesh has no tetrahedra"));
    }
    let n = mesh.vertices.len();
    for (i, p) in mesh.vertices.iter().enumerate() {
        if p.iter().any(|c| !c.is_finite()) {
            return Err(Error::mesh(format!(
                "vertex {i} has a non-finite coordinate {p:?}"
            )));
        }
    }
    let mut inverted = Vec::new();
    for (t, tet) in mesh.tets.iter().enumerate() {
        if let Some(&v) = tet.iter().find(|&&v| v as usize >= n) {
            return Err(Error::mesh(format!(
                "tet {t}{} references vertex {v}, but there are only {n} vertices",
                at(t)
            )));
        }
        for a in 0..4 {
            for b in a + 1..4 {
                if tet[a] == tet[b] {
                    return Err(Error::mesh(format!(
                        "tet {t}{} repeats vertex {}: {tet:?}",
                        at(t),
                        tet[a]
                    )));
                }
            }
        }
        let p = mesh.tet_corners(t);
        let vol = super::signed_volume(&p);
        let mut longest2 = 0.0f64;
        for a in 0..4 {
            for b in a + 1..4 {
                let d2: f64 = (0..3).map(|k| (p[a][k] - p[b][k]).powi(2)).sum();
                longest2 = longest2.max(d2);
            }
        }
        if vol.abs() <= DEGENERATE_RATIO * longest2.powf(1.5) {
            return Err(Error::mesh(format!(
                "tet {t}{} {tet:?} has zero volume ({vol:e})",
                at(t)
            )));
        }
        if vol < 0.0 {
            inverted.push(t);
        }
    }
    if !inverted.is_empty() {
        if !opts.reorient {
            return Err(Error::mesh(format!(
                "{} tets are inverted (negative volume), first is tet {}{}; pass --reorient to flip them",
                inverted.len(),
                inverted[0],
                at(inverted[0])
            )));
        }
        for &t in &inverted {
            mesh.tets[t].swap(2, 3);
        }
        report.flipped_tets = inverted.len();
        report
            .warnings
            .push(format!("flipped {} inverted tets", inverted.len()));
    }
    report.removed_vertices = remove_unreferenced_vertices(mesh);
    if report.removed_vertices > 0 {
        report.warnings.push(format!(
            "removed {} vertices not used by any tet",
            report.removed_vertices
        ));
    }
    report.components = connected_components(mesh).1;
    if report.components > 1 {
        report.warnings.push(format!(
            "the mesh has {} disconnected components",
            report.components
        ));
    }
    Ok(report)
}

/// Drops vertices no tet uses, renumbering the rest in their original order.
fn remove_unreferenced_vertices(mesh: &mut TetMesh) -> usize {
    let mut used = vec![false; mesh.vertices.len()];
    for tet in &mesh.tets {
        for &v in tet {
            used[v as usize] = true;
        }
    }
    let unused = used.iter().filter(|u| !**u).count();
    if unused == 0 {
        return 0;
    }
    let mut new_index = vec![u32::MAX; used.len()];
    let mut kept = Vec::with_capacity(used.len() - unused);
    for (i, &u) in used.iter().enumerate() {
        if u {
            new_index[i] = kept.len() as u32;
            kept.push(mesh.vertices[i]);
        }
    }
    mesh.vertices = kept;
    for tet in &mut mesh.tets {
        for v in tet.iter_mut() {
            *v = new_index[*v as usize];
        }
    }
    unused
}
