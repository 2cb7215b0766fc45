//! Builds what the reduced integrator reads for a prepared scene: the subspace (eigenmodes,
//! cached when asked, or POD of a full-space run), its clusters, and the simulator. Nothing is
//! built for the full-space integrator.

use super::{Prepared, SceneSpec, SubspaceKind};
use crate::cubature::{Clusters, KMeansOptions, basis_features, cluster_tets};
use crate::error::Result;
use crate::fem::{ElementGeometry, mass};
use crate::sim::ReducedSim;
use crate::subspace::cache::compute_modes_cached;
use crate::subspace::{ModeKind, ModeOptions, RigOrthogonality, Subspace, compute_modes, pod::pod};
use faer::Mat;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// A subspace with its clustering features and how long it took.
pub struct BuiltSubspace {
    pub basis: Arc<dyn Subspace>,
    /// Per-vertex features for k-means (n × `feature_dim`, row-major).
    pub features: Vec<f64>,
    pub feature_dim: usize,
    pub seconds: f64,
    pub from_cache: bool,
}

/// A full-space run of a scene: per-step displacements (3n × steps; with a rig, the secondary
/// motion, the rig's part being prescribed), step times, setup time.
pub struct FullRun {
    pub frames: Mat<f64>,
    pub step_seconds: Vec<f64>,
    pub setup_s: f64,
}

/// Runs the scene's full-space integrator for `steps` steps, keeping every displacement: the
/// snapshots of POD and the reference of error measurements.
pub fn full_space_run(prep: &Prepared, spec: &SceneSpec, steps: usize) -> Result<FullRun> {
    let t = Instant::now();
    let mut sim = prep.full_space_sim(spec)?;
    let setup_s = t.elapsed().as_secs_f64();
    let n3 = 3 * prep.mesh.num_vertices();
    let mut frames = Mat::<f64>::zeros(n3, steps);
    let mut step_seconds = Vec::with_capacity(steps);
    for s in 0..steps {
        let t = Instant::now();
        sim.step()?;
        step_seconds.push(t.elapsed().as_secs_f64());
        let u = sim.secondary_displacement();
        for i in 0..n3 {
            frames[(i, s)] = u[i];
        }
    }
    Ok(FullRun {
        frames,
        step_seconds,
        setup_s,
    })
}

/// The subspace of kind `kind` with `modes` modes for this scene (pins included). POD uses
/// `snapshots` when given, else runs the full-space integrator for `snapshot_steps` steps.
pub fn build_subspace(
    prep: &Prepared,
    spec: &SceneSpec,
    kind: SubspaceKind,
    modes: usize,
    cache: Option<&Path>,
    snapshots: Option<&Mat<f64>>,
    snapshot_steps: usize,
) -> Result<BuiltSubspace> {
    let t0 = Instant::now();
    let pinned = prep.pinned.iter().any(|&p| p).then(|| prep.pinned.clone());
    let n = prep.mesh.num_vertices();
    let mode_kind = match kind {
        SubspaceKind::Skinning => Some(ModeKind::Skinning),
        SubspaceKind::Displacement => Some(ModeKind::Displacement),
        SubspaceKind::Pod | SubspaceKind::Neural => None,
    };
    if let Some(mk) = mode_kind {
        let opts = ModeOptions {
            kind: mk,
            mass: spec.solve.mass,
            count: modes,
            pinned,
            rig: prep.rig.as_ref().map(|r| RigOrthogonality {
                handle_weights: r.rig.weights.clone(),
                leak_weight: r.leak.clone(),
            }),
        };
        let (m, from_cache) = match cache {
            Some(dir) => {
                let format = spec
                    .subspace
                    .as_ref()
                    .map(|s| s.cache_format)
                    .unwrap_or_default();
                compute_modes_cached(&prep.mesh, &prep.materials, &opts, dir, format)?
            }
            None => (compute_modes(&prep.mesh, &prep.materials, &opts)?, false),
        };
        let (features, feature_dim) = m.cluster_features(n);
        let basis: Arc<dyn Subspace> = match mk {
            ModeKind::Skinning => Arc::new(m.skinning_basis(&prep.mesh)),
            ModeKind::Displacement => Arc::new(m.displacement_basis(n)),
        };
        return Ok(BuiltSubspace {
            basis,
            features,
            feature_dim,
            seconds: t0.elapsed().as_secs_f64(),
            from_cache,
        });
    }
    let geom = ElementGeometry::new(&prep.mesh)?;
    let vm = mass::lumped_vertex_masses(&prep.mesh, &geom, &prep.materials.density());
    let dof_mass: Vec<f64> = vm.iter().flat_map(|&m| [m; 3]).collect();
    let basis = if kind == SubspaceKind::Neural {
        neural_subspace(prep, spec, modes, &dof_mass)?
    } else {
        let owned;
        let snaps = match snapshots {
            Some(s) => s,
            None => {
                owned = full_space_run(prep, spec, snapshot_steps)?.frames;
                &owned
            }
        };
        pod(snaps, &dof_mass, modes)?.basis
    };
    let basis = Arc::new(basis);
    let (features, feature_dim) = basis_features(basis.as_ref());
    Ok(BuiltSubspace {
        basis,
        features,
        feature_dim,
        seconds: t0.elapsed().as_secs_f64(),
        from_cache: false,
    })
}

/// The scene's trained field on its mesh; `modes`, when given (≠ 0), must be the field's k.
fn neural_subspace(
    prep: &Prepared,
    spec: &SceneSpec,
    modes: usize,
    dof_mass: &[f64],
) -> Result<crate::subspace::DenseBasis> {
    let path = spec
        .subspace
        .as_ref()
        .and_then(|s| s.model.as_ref())
        .ok_or_else(|| {
            crate::error::Error::param("subspace.model", "a neural subspace needs a model file")
        })?;
    let field = romflex_training::FieldWeights::load(path)?;
    if modes != 0 && modes != field.k {
        return Err(crate::error::Error::param(
            "subspace.modes",
            format!("{} has k = {}, not {modes}", path.display(), field.k),
        ));
    }
    let pinned = prep.pinned.iter().any(|&p| p).then_some(&prep.pinned[..]);
    crate::neural::neural_basis(&field, &prep.mesh.vertices, dof_mass, pinned)
}

/// Clusters of the scene's tets on the subspace's features.
pub fn build_clusters(
    prep: &Prepared,
    sub: &BuiltSubspace,
    count: usize,
    seed: u64,
) -> Result<Clusters> {
    let volumes: Vec<f64> = (0..prep.mesh.num_tets())
        .map(|t| prep.mesh.signed_volume(t))
        .collect();
    cluster_tets(
        &prep.mesh,
        &volumes,
        &sub.features,
        sub.feature_dim,
        &KMeansOptions {
            count,
            seed,
            max_iters: 100,
        },
    )
}

impl Prepared {
    /// The reduced simulator for this scene on `basis` and `clusters`, initial velocity set.
    pub fn reduced_sim(
        &self,
        spec: &SceneSpec,
        basis: Arc<dyn Subspace>,
        clusters: &Clusters,
    ) -> Result<ReducedSim> {
        let mut sim = ReducedSim::new(
            &self.mesh,
            &self.materials.lame(),
            &self.materials.density(),
            basis,
            clusters,
            Some(&self.loads),
            Some(&self.pinned),
            self.rig.as_ref().map(|r| &r.rig),
            spec.sim_config(),
        )?;
        if self.velocity.iter().any(|&v| v != 0.0) {
            sim.set_velocity(&self.velocity)?;
        }
        Ok(sim)
    }
}
