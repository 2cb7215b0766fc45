//! Modal actuation (Benchekroun et al., "Actuators à la Mode", SIGGRAPH Asia 2024): the body's
//! own low-frequency displacement modes are its muscles. A few of them, chosen by index, are
//! driven by sinusoidal signals ([`Signal`]); the active energy ([`crate::sim::active`]) pulls
//! each active cluster toward the deformation the modes ask for, in the cluster's own frame.

pub mod signal;

pub use signal::{Signal, Sinusoid};

use crate::cubature::Clusters;
use crate::error::{Error, Result};
use crate::fem::{ElementGeometry, MassKind, MaterialField};
use crate::mesh::TetMesh;
use crate::subspace::{ModeKind, ModeOptions, compute_modes};
use faer::Mat;
use nalgebra::{Matrix3, Vector3};
use std::time::Instant;

/// Eigenvalues below this fraction of the largest computed one are rigid motions.
const RIGID_TOL: f64 = 1e-8;

/// The actuation modes: free-body displacement modes (rigid ones skipped) chosen by index and
/// scaled so that amplitude 1 is the mode at its strain limit.
#[derive(Debug, Clone)]
pub struct ActuationModes {
    /// 3n × m_a, column i the mode `indices[i]` scaled by `scale[i]`.
    pub modes: Mat<f64>,
    pub indices: Vec<usize>,
    /// Their eigenvalues (ω², 1/s²).
    pub eigenvalues: Vec<f64>,
    /// Factor applied to each M-normalized mode: max_t ‖∇D_i|_t‖_F · scale = `max_strain`.
    pub scale: Vec<f64>,
    pub seconds: f64,
}

/// Free-body displacement modes K D = M D Λ of `mesh` (no pins: the actuators act on the whole
/// body), indexed from the first non-rigid mode; each scaled so that its largest per-tet
/// displacement gradient has Frobenius norm `max_strain` (the reference's Dirichlet-density
/// limit), so a unit signal is a sane deformation. With `planar = Some(axis)` (a body held in
/// the plane orthogonal to that axis) only the in-plane modes count (less than half their
/// motion along the axis), and their small out-of-plane part is removed.
pub fn actuation_modes(
    mesh: &TetMesh,
    materials: &MaterialField,
    indices: &[usize],
    max_strain: f64,
    planar: Option<usize>,
) -> Result<ActuationModes> {
    if indices.is_empty() {
        return Err(Error::param("actuation.modes", "choose at least one mode"));
    }
    if !(max_strain.is_finite() && max_strain > 0.0) {
        return Err(Error::param(
            "actuation.max_strain",
            format!("must be positive, got {max_strain}"),
        ));
    }
    let mut sorted = indices.to_vec();
    sorted.sort_unstable();
    if sorted.windows(2).any(|w| w[0] == w[1]) {
        return Err(Error::param("actuation.modes", "a mode is listed twice"));
    }
    let t0 = Instant::now();
    let n = mesh.num_vertices();
    let (_, components) = crate::mesh::connected_components(mesh);
    let rigid = 6 * components;
    let top = *sorted.last().unwrap();
    const MAX_MODE: usize = 200;
    if top >= MAX_MODE {
        return Err(Error::param(
            "actuation.modes",
            format!("mode index {top} is beyond the supported {MAX_MODE} lowest modes"),
        ));
    }
    // In a plane, out-of-plane modes interleave with the in-plane ones: search 4× as many.
    let wanted = if planar.is_some() {
        4 * (top + 1)
    } else {
        top + 1
    };
    let modes = compute_modes(
        mesh,
        materials,
        &ModeOptions {
            kind: ModeKind::Displacement,
            count: rigid + wanted.min(MAX_MODE),
            pinned: None,
            rig: None,
            mass: MassKind::Lumped,
        },
    )?;
    let values = &modes.pairs.values;
    let largest = values.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    let zeros = values
        .iter()
        .filter(|v| v.abs() <= RIGID_TOL * largest)
        .count();
    if zeros != rigid {
        return Err(Error::Solver(format!(
            "the free body has {zeros} near-zero modes, expected {rigid} rigid ones for {components} \
             connected piece(s)"
        )));
    }
    let mut basis = modes.displacement_basis(n);
    // The deforming modes the indices count, in order.
    let candidates: Vec<usize> = (rigid..values.len())
        .filter(|&col| {
            let Some(axis) = planar else { return true };
            let (mut along, mut all) = (0.0, 0.0);
            for r in 0..3 * n {
                let v = basis.columns[(r, col)].powi(2);
                all += v;
                if r % 3 == axis {
                    along += v;
                }
            }
            along < 0.5 * all
        })
        .collect();
    if candidates.len() <= top {
        return Err(Error::param(
            "actuation.modes",
            format!(
                "mode index {top} is beyond the {} {}modes found",
                candidates.len(),
                if planar.is_some() { "in-plane " } else { "" }
            ),
        ));
    }
    if let Some(axis) = planar {
        for &col in &candidates {
            for v in 0..n {
                basis.columns[(3 * v + axis, col)] = 0.0;
            }
        }
    }
    let geom = ElementGeometry::new(mesh)?;
    let mut out = Mat::<f64>::zeros(3 * n, indices.len());
    let mut scale = Vec::with_capacity(indices.len());
    let mut eigenvalues = Vec::with_capacity(indices.len());
    for (c, &i) in indices.iter().enumerate() {
        let col = candidates[i];
        let strain = (0..mesh.num_tets())
            .map(|t| {
                let mut g = Matrix3::<f64>::zeros();
                for (a, &v) in mesh.tets[t].iter().enumerate() {
                    let v = v as usize;
                    let d = Vector3::new(
                        basis.columns[(3 * v, col)],
                        basis.columns[(3 * v + 1, col)],
                        basis.columns[(3 * v + 2, col)],
                    );
                    g += d * geom.grads[t][a].transpose();
                }
                g.norm()
            })
            .fold(0.0f64, f64::max);
        if !(strain > 0.0 && strain.is_finite()) {
            return Err(Error::Solver(format!("actuation mode {i} has no strain")));
        }
        let s = max_strain / strain;
        for r in 0..3 * n {
            out[(r, c)] = s * basis.columns[(r, col)];
        }
        scale.push(s);
        eigenvalues.push(values[col]);
    }
    Ok(ActuationModes {
        modes: out,
        indices: indices.to_vec(),
        eigenvalues,
        scale,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Everything the reduced integrator needs to actuate a body.
#[derive(Debug, Clone)]
pub struct Actuation {
    /// D, 3n × m_a (amplitude 1 = the strain limit).
    pub modes: Mat<f64>,
    /// γ per tet (Pa; zero where the body is passive).
    pub stiffness: Vec<f64>,
    /// The active clusters (each fits one rotation of its target).
    pub clusters: Clusters,
    pub signal: Signal,
}

impl Actuation {
    /// Checks that the parts agree with each other and with a mesh of `n` vertices, `nt` tets.
    pub fn validate(&self, n: usize, nt: usize) -> Result<()> {
        if self.modes.nrows() != 3 * n {
            return Err(Error::param(
                "actuation.modes",
                format!("{} rows, the mesh has {n} vertices", self.modes.nrows()),
            ));
        }
        if self.stiffness.len() != nt || self.clusters.of_tet.len() != nt {
            return Err(Error::param(
                "actuation",
                "stiffness and clusters need one entry per tet",
            ));
        }
        if let Some(t) = self
            .stiffness
            .iter()
            .position(|g| !(g.is_finite() && *g >= 0.0))
        {
            return Err(Error::param(
                "actuation.stiffness",
                format!(
                    "tet {t}: must be finite and non-negative, got {}",
                    self.stiffness[t]
                ),
            ));
        }
        self.signal.check_for(self.modes.ncols())
    }
}
