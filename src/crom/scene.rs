//! A CROM model on a prepared body: the decoder at the mesh's vertices (pins held at rest),
//! sample tets chosen by k-means on the decoder's Jacobian at the rest latent (the nonlinear
//! analogue of clustering on the modes: tets that move alike share a sample), one
//! representative tet per cluster carrying its volume, and the latent integrator on them.

use super::frame::model_decoder;
use super::latent::{LatentCubature, LatentSim};
use super::projection::{ProjectionOptions, project};
use crate::body::Body;
use crate::cubature::{KMeansOptions, cluster_tets, tet_features};
use crate::error::{Error, Result};
use crate::fem::ElementGeometry;
use crate::sim::SimConfig;
use romflex_training::{CromWeights, DecodeScratch};
use std::time::Instant;

/// What building the latent simulator took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatentBuild {
    /// r.
    pub latent: usize,
    /// Sample tets (clusters after splitting into connected pieces).
    pub samples: usize,
    /// Vertices a step decodes.
    pub stencil: usize,
    /// Rest latent, Jacobian features and k-means.
    pub cubature_s: f64,
    pub setup_s: f64,
}

/// Most vertices the rest latent is projected from (evenly strided).
const REST_PROJECTION_VERTICES: usize = 4096;

/// The latent simulator of `model` on `body` with `samples` k-means clusters of tets (every
/// tet when `samples` ≥ the tet count).
pub fn latent_sim(
    body: &Body,
    model: &CromWeights,
    samples: usize,
    seed: u64,
    config: SimConfig,
) -> Result<(LatentSim, LatentBuild)> {
    if body.rig.is_some() || !body.drives.is_empty() || body.actuation.is_some() {
        return Err(Error::param(
            "subspace",
            "kind = \"crom\" runs free or pinned bodies under loads: no rig, drives or actuation yet",
        ));
    }
    if body.contact.is_some() {
        return Err(Error::param(
            "subspace",
            "kind = \"crom\" has no contact yet",
        ));
    }
    let t0 = Instant::now();
    let mesh = &body.mesh;
    let n = mesh.num_vertices();
    let decoder = model_decoder(model, &mesh.vertices, Some(&body.pinned))?;
    let r = decoder.latent_dim();
    // The rest latent (the decoder need not give u = 0 at q = 0) from a strided subset.
    let step = n.div_ceil(REST_PROJECTION_VERTICES).max(1);
    let vertices: Vec<usize> = (0..n).step_by(step).collect();
    let rest = project(
        decoder.as_ref(),
        &vertices,
        &vec![1.0; vertices.len()],
        &vec![[0.0; 3]; vertices.len()],
        &vec![0.0; r],
        ProjectionOptions::default(),
    )?;
    // Features: ∂u_v/∂q at the rest latent, 3r per vertex.
    let f = 3 * r;
    let mut features = vec![0.0; n * f];
    {
        use rayon::prelude::*;
        let dec = decoder.as_ref();
        features.par_chunks_mut(f).enumerate().for_each_init(
            DecodeScratch::default,
            |scratch, (v, row)| {
                dec.displacement(v, &rest.q, Some(row), scratch);
            },
        );
    }
    let geometry = ElementGeometry::new(mesh)?;
    // As many samples as tets: every tet with its own volume (exact integration, the error
    // budget's Galerkin run), not k-means that could merge tets with equal features.
    let cubature = if samples >= mesh.num_tets() {
        LatentCubature::every_tet(mesh.num_tets())
    } else {
        let clusters = cluster_tets(
            mesh,
            &geometry.volume,
            &body.materials.tet_stiffness(),
            &features,
            f,
            &KMeansOptions {
                count: samples,
                seed,
                max_iters: 100,
            },
        )?;
        LatentCubature::representatives(
            &clusters,
            &tet_features(mesh, &features, f),
            f,
            &geometry.volume,
        )?
    };
    let cubature_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let mut sim = LatentSim::new(
        mesh,
        &geometry,
        &body.materials.lame(),
        &body.materials.density(),
        body.energy,
        Some(&body.loads),
        decoder,
        &cubature,
        config,
    )?;
    if body.velocity.iter().any(|&v| v != 0.0) {
        sim.set_velocity(&body.velocity)?;
    }
    let build = LatentBuild {
        latent: r,
        samples: cubature.tets.len(),
        stencil: sim.stencil().len(),
        cubature_s,
        setup_s: t1.elapsed().as_secs_f64(),
    };
    Ok((sim, build))
}

/// The space-time relative M-norm error of the best latent fit of each `reference` frame
/// (columns, flat 3n displacements): Gauss–Newton in the mass norm at every vertex, warm
/// started from the previous frame's latent. The floor the decoder sets, whatever the
/// dynamics do (the nonlinear analogue of a linear subspace's projection error).
pub fn projection_floor(
    body: &Body,
    model: &CromWeights,
    reference: &faer::Mat<f64>,
    dof_mass: &[f64],
) -> Result<f64> {
    let n = body.mesh.num_vertices();
    let decoder = model_decoder(model, &body.mesh.vertices, Some(&body.pinned))?;
    let decoder = decoder.as_ref();
    let vertices: Vec<usize> = (0..n).collect();
    let weights: Vec<f64> = (0..n).map(|v| dof_mass[3 * v]).collect();
    let mut q = project(
        decoder,
        &vertices,
        &weights,
        &vec![[0.0; 3]; n],
        &vec![0.0; decoder.latent_dim()],
        ProjectionOptions::default(),
    )?
    .q;
    let (mut err, mut size) = (0.0, 0.0);
    for s in 0..reference.ncols() {
        let targets: Vec<[f64; 3]> = (0..n)
            .map(|v| std::array::from_fn(|c| reference[(3 * v + c, s)]))
            .collect();
        q = project(
            decoder,
            &vertices,
            &weights,
            &targets,
            &q,
            ProjectionOptions::default(),
        )?
        .q;
        let u = super::decoder::decode_all(decoder, &q);
        for i in 0..3 * n {
            err += dof_mass[i] * (u[i] - reference[(i, s)]).powi(2);
            size += dof_mass[i] * reference[(i, s)].powi(2);
        }
    }
    Ok(if size > 0.0 { (err / size).sqrt() } else { 0.0 })
}
