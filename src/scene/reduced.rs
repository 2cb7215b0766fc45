//! Builds what the reduced integrator reads for a prepared scene: the subspace (eigenmodes,
//! cached when asked, or POD of a full-space run), its clusters, and the simulator. Nothing is
//! built for the full-space integrator.

use super::{SceneSpec, SubspaceKind};
use crate::body::Body;
pub use crate::body::BuiltSubspace;
use crate::cubature::Clusters;
use crate::error::{Error, Result};
use crate::neural::snapshots::{Sequence, SnapshotSet};
use crate::subspace::ModeKind;
use faer::Mat;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// A full-space run of a scene: per-step displacements (3n × steps; with a rig, the secondary
/// motion, the rig's part being prescribed), step times, setup time.
#[derive(Debug, Clone)]
pub struct FullRun {
    pub frames: Mat<f64>,
    pub step_seconds: Vec<f64>,
    pub setup_s: f64,
    /// Steps whose Newton solve did not meet its tolerance (a failed line search included).
    pub unconverged_steps: usize,
}

impl FullRun {
    /// The run as a snapshot sequence over the mesh's rest `points`, keeping every `every`-th
    /// frame (frame s is at time (s + 1)·dt): how runs are stored and trained on.
    pub fn to_sequence(&self, name: &str, points: &[[f64; 3]], dt: f64, every: usize) -> Sequence {
        let keep: Vec<usize> = (0..self.frames.ncols())
            .filter(|s| (s + 1) % every.max(1) == 0)
            .collect();
        Sequence {
            name: name.to_string(),
            points: points.to_vec(),
            times: keep.iter().map(|&s| (s + 1) as f64 * dt).collect(),
            frames: keep
                .iter()
                .map(|&s| self.frames.col(s).iter().copied().collect())
                .collect(),
        }
    }
}

/// Runs the scene's full-space integrator for `steps` steps, keeping every displacement: the
/// snapshots of POD and the reference of error measurements.
pub fn full_space_run(prep: &Body, spec: &SceneSpec, steps: usize) -> Result<FullRun> {
    full_space_run_of(prep, spec.sim_config(), steps)
}

/// [`full_space_run`] of a body with a simulator configuration (no scene needed).
pub fn full_space_run_of(
    prep: &Body,
    config: crate::sim::SimConfig,
    steps: usize,
) -> Result<FullRun> {
    let t = Instant::now();
    let mut sim = prep.full_space_sim(config)?;
    let setup_s = t.elapsed().as_secs_f64();
    let n3 = 3 * prep.mesh.num_vertices();
    let mut frames = Mat::<f64>::zeros(n3, steps);
    let mut step_seconds = Vec::with_capacity(steps);
    let mut unconverged_steps = 0;
    for s in 0..steps {
        let t = Instant::now();
        unconverged_steps += usize::from(!sim.step()?.converged);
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
        unconverged_steps,
    })
}

/// [`full_space_run`], stored in `cache` (a native snapshot file, with a JSON sidecar
/// `<cache>.json` holding the run's key, step times and convergence) and read back from it
/// when the key matches: the key hashes what determines the run by content
/// ([`reference_key`]), so a changed scene runs again instead of being compared against a
/// stale reference.
pub fn full_space_run_cached(
    prep: &Body,
    spec: &SceneSpec,
    steps: usize,
    cache: Option<&Path>,
) -> Result<FullRun> {
    let Some(path) = cache else {
        return full_space_run(prep, spec, steps);
    };
    let key = reference_key(prep, spec, steps)?;
    let sidecar = path.with_extension("json");
    if let Some(run) = read_reference(path, &sidecar, &key, prep, steps)? {
        return Ok(run);
    }
    let run = full_space_run(prep, spec, steps)?;
    let set = SnapshotSet {
        sequences: vec![run.to_sequence("reference", &prep.mesh.vertices, spec.solve.dt, 1)],
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    set.save(path)?;
    let meta = ReferenceMeta {
        key,
        step_seconds: run.step_seconds.clone(),
        setup_s: run.setup_s,
        unconverged_steps: run.unconverged_steps,
    };
    let json = serde_json::to_string(&meta).expect("metadata serializes");
    std::fs::write(&sidecar, json).map_err(|e| Error::io(&sidecar, e))?;
    Ok(run)
}

#[derive(serde::Serialize, serde::Deserialize)]
struct ReferenceMeta {
    key: String,
    step_seconds: Vec<f64>,
    setup_s: f64,
    unconverged_steps: usize,
}

/// Hashes what determines a full-space run, by content (so a scene moved to another folder, or
/// naming its files by other paths, finds its stored run, and a changed file does not): the mesh,
/// per-tet materials and energy, pins, loads, initial velocity, the rig's weights, leak and
/// pose at every step, and the solver settings.
fn reference_key(prep: &Body, spec: &SceneSpec, steps: usize) -> Result<String> {
    let mut b: Vec<u8> = Vec::new();
    let mut f = |v: f64| b.extend_from_slice(&v.to_le_bytes());
    prep.mesh.vertices.iter().flatten().for_each(|&c| f(c));
    prep.mesh.tets.iter().flatten().for_each(|&v| f(v as f64));
    for m in &prep.materials.materials {
        [m.youngs, m.poisson, m.density]
            .into_iter()
            .for_each(&mut f);
    }
    prep.pinned.iter().for_each(|&p| f(f64::from(u8::from(p))));
    prep.loads.iter().chain(&prep.velocity).for_each(|&v| f(v));
    let s = &spec.solve;
    [
        s.dt,
        s.tol,
        s.rayleigh_alpha,
        s.rayleigh_beta,
        s.max_iters as f64,
        steps as f64,
    ]
    .into_iter()
    .chain(s.gravity)
    .for_each(&mut f);
    if let Some(r) = &prep.rig {
        r.rig
            .weights
            .col_iter()
            .for_each(|c| c.iter().for_each(|&w| f(w)));
        r.leak.iter().for_each(|&d| f(d));
        for step in 0..=steps {
            r.rig
                .animation
                .coordinates_at(step as f64 * s.dt)?
                .into_iter()
                .for_each(&mut f);
        }
    }
    let settings = serde_json::to_vec(&(spec.material.model, s.mass, s.kind)).expect("serializes");
    b.extend_from_slice(&settings);
    Ok(crate::subspace::cache::fingerprint(&b))
}

/// The stored run when both files exist and the key matches; None when it must be run again.
fn read_reference(
    path: &Path,
    sidecar: &Path,
    key: &str,
    prep: &Body,
    steps: usize,
) -> Result<Option<FullRun>> {
    let Ok(text) = std::fs::read_to_string(sidecar) else {
        return Ok(None);
    };
    let meta: ReferenceMeta = serde_json::from_str(&text).map_err(|e| Error::Parse {
        file: sidecar.to_path_buf(),
        at: crate::error::Location::Line(e.line()),
        msg: e.to_string(),
    })?;
    if meta.key != key || !path.exists() {
        return Ok(None);
    }
    let set = SnapshotSet::load(path)?;
    let seq = match set.sequences.as_slice() {
        [s] if s.frames.len() == steps && s.points.len() == prep.mesh.num_vertices() => s,
        _ => {
            return Err(Error::param(
                "reference",
                format!(
                    "{} does not hold {steps} frames of this mesh",
                    path.display()
                ),
            ));
        }
    };
    let n3 = 3 * prep.mesh.num_vertices();
    let frames = Mat::from_fn(n3, steps, |i, s| seq.frames[s][i]);
    Ok(Some(FullRun {
        frames,
        step_seconds: meta.step_seconds,
        setup_s: meta.setup_s,
        unconverged_steps: meta.unconverged_steps,
    }))
}

/// The subspace of kind `kind` with `modes` modes for this scene (pins included). POD uses
/// `snapshots` when given, else the runs of `subspace.snapshot_scenes` when it lists any
/// ([`training_snapshots`]), else this scene's own full-space run of `snapshot_steps` steps.
pub fn build_subspace(
    prep: &Body,
    spec: &SceneSpec,
    kind: SubspaceKind,
    modes: usize,
    cache: Option<&Path>,
    snapshots: Option<&Mat<f64>>,
    snapshot_steps: usize,
) -> Result<BuiltSubspace> {
    let mode_kind = match kind {
        SubspaceKind::Skinning => Some(ModeKind::Skinning),
        SubspaceKind::Displacement => Some(ModeKind::Displacement),
        SubspaceKind::Pod | SubspaceKind::Neural | SubspaceKind::ShapeSpace => None,
        SubspaceKind::Crom => {
            return Err(crate::error::Error::param(
                "subspace.kind",
                "a CROM decoder is not a linear basis: it runs with CROM's latent integrator",
            ));
        }
    };
    if let Some(mk) = mode_kind {
        let format = spec
            .subspace
            .as_ref()
            .map(|s| s.cache_format)
            .unwrap_or_default();
        let pins = spec.subspace.as_ref().map(|s| s.pins).unwrap_or_default();
        return prep.eigenmodes_with(
            mk,
            modes,
            spec.solve.mass,
            cache.map(|dir| (dir, format)),
            pins,
        );
    }
    if kind == SubspaceKind::ShapeSpace {
        let sub = spec.subspace.as_ref().expect("a shape_space subspace");
        let (Some(model), Some(beta)) = (&sub.model, &sub.beta) else {
            return Err(crate::error::Error::param(
                "subspace",
                "kind = \"shape_space\" needs `model` and `beta`",
            ));
        };
        let field = crate::shape_space::load_field(model)?;
        return prep.shape_space(&field, beta, modes, sub.transfer.unwrap_or_default());
    }
    if kind == SubspaceKind::Neural {
        let t0 = Instant::now();
        let basis = prep.rig_orthogonal(neural_subspace(prep, spec, modes)?)?;
        let mut built = prep.subspace_from(Arc::new(basis));
        built.seconds = t0.elapsed().as_secs_f64();
        return Ok(built);
    }
    let owned;
    let training = spec
        .subspace
        .as_ref()
        .map(|s| s.snapshot_scenes.as_slice())
        .unwrap_or_default();
    let snaps = match snapshots {
        Some(s) => s,
        None if !training.is_empty() => {
            owned = training_snapshots(prep, training, cache)?.frames;
            &owned
        }
        None => {
            owned = full_space_run(prep, spec, snapshot_steps)?.frames;
            &owned
        }
    };
    let sub = spec.subspace.as_ref();
    let format = sub.map(|s| s.cache_format).unwrap_or_default();
    prep.pod_subspace(
        snaps,
        modes,
        sub.map_or(0, |s| s.vibration_modes),
        cache.map(|dir| (dir, format)),
    )
}

/// The full-space runs of POD's training scenes, their frames side by side. Each must be on
/// this scene's mesh and, with a rig, have its weights and leak (so that every snapshot
/// satisfies this scene's rig constraint). With `cache`, each run is stored there
/// (`snapshots-<scene>.rfsnap`) and reused while its scene is unchanged.
pub fn training_snapshots(
    prep: &Body,
    scenes: &[PathBuf],
    cache: Option<&Path>,
) -> Result<TrainingRuns> {
    let mut runs = Vec::with_capacity(scenes.len());
    let mut seconds = 0.0;
    for path in scenes {
        let scene = super::Scene::load(path)?;
        let other = super::prepare(&scene)?;
        let mismatch = |what: &str| {
            Error::param(
                "subspace.snapshot_scenes",
                format!("{}: {what} differs from this scene's", path.display()),
            )
        };
        if other.mesh.vertices != prep.mesh.vertices || other.mesh.tets != prep.mesh.tets {
            return Err(mismatch("the mesh"));
        }
        match (&prep.rig, &other.rig) {
            (None, None) => {}
            (Some(a), Some(b)) if a.rig.weights == b.rig.weights && a.leak == b.leak => {}
            _ => return Err(mismatch("the rig (its weights or momentum leak)")),
        }
        let stem = path.file_stem().unwrap_or_default().to_string_lossy();
        let stored = cache.map(|dir| dir.join(format!("snapshots-{stem}.rfsnap")));
        let run = full_space_run_cached(
            &other,
            &scene.spec,
            scene.spec.solve.steps,
            stored.as_deref(),
        )?;
        seconds += run.setup_s + run.step_seconds.iter().sum::<f64>();
        runs.push(run.frames);
    }
    let total = runs.iter().map(|r| r.ncols()).sum();
    let mut frames = Mat::<f64>::zeros(3 * prep.mesh.num_vertices(), total);
    let mut at = 0;
    for r in &runs {
        frames.as_mut().subcols_mut(at, r.ncols()).copy_from(r);
        at += r.ncols();
    }
    Ok(TrainingRuns { frames, seconds })
}

/// POD's training snapshots and what their full-space runs cost (as run, also when read back
/// from the cache): an offline cost, like training a neural field, not part of a precompute.
pub struct TrainingRuns {
    pub frames: Mat<f64>,
    pub seconds: f64,
}

/// The scene's trained field on its mesh; `modes`, when given (≠ 0), must be the field's k.
fn neural_subspace(
    prep: &Body,
    spec: &SceneSpec,
    modes: usize,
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
    crate::neural::neural_basis(&field, &prep.mesh.vertices, &prep.dof_mass()?, pinned)
}

/// Clusters of the scene's tets on the subspace's features.
pub fn build_clusters(
    prep: &Body,
    sub: &BuiltSubspace,
    count: usize,
    seed: u64,
) -> Result<Clusters> {
    prep.clusters(sub, count, seed)
}
