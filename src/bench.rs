//! `romflex bench`: run time against error. One full-space reference run of a scene, then the
//! reduced integrator over a sweep of mode and cluster counts, each measured against the
//! reference frame by frame: e_t = ‖u_red − u_full‖_M / ‖u_full‖_M, reported as its maximum.

use crate::cubature::Clusters;
use crate::error::{Error, Result};
use crate::fem::operators::vertex_mass_operator;
use crate::fem::{ElementGeometry, mass};
use crate::scene::reduced::{
    build_clusters, build_subspace, full_space_run_cached, training_snapshots,
};
use crate::scene::{Integrator, Scene, SubspaceKind, prepare};
use crate::sim::ClusterRotations;
use crate::sim::MassKind;
use faer::Mat;
use serde::Serialize;
use std::time::Instant;

#[derive(Debug, Clone, Serialize)]
pub struct SweepRun {
    pub kind: SubspaceKind,
    pub modes: usize,
    /// POD: the displacement eigenmodes added to its `modes` vectors
    /// (`subspace.vibration_modes`); 0 for every other kind.
    pub vibration_modes: usize,
    pub clusters: usize,
    /// How the clustered energy rotates a cluster (one rotation, or a linear field).
    pub cluster_rotations: ClusterRotations,
    /// Reduced dimension k and clusters after splitting into connected pieces.
    pub dim: usize,
    pub clusters_used: usize,
    pub precompute_s: f64,
    pub ms_per_step: f64,
    pub max_rel_error: f64,
    /// Space-time relative error (Σ_t ‖e_t‖²_M / Σ_t ‖u_t‖²_M)^½: not dominated by the frames
    /// where an oscillating reference passes through zero.
    pub trajectory_rel_error: f64,
    /// The space-time error of the reference's best approximation in the subspace (its
    /// M-orthogonal projection, frame by frame): the floor the subspace sets, whatever the
    /// clusters and the integrator do.
    pub projection_rel_error: f64,
    pub mean_iterations: f64,
    /// POD built from the reference run itself (no `snapshot_scenes`): its errors are in
    /// sample, a best case rather than a prediction.
    pub in_sample: bool,
    /// Steps that stopped at the iteration cap before meeting the tolerance.
    pub unconverged_steps: usize,
    /// Per step ([`error_over_time`]); plotted by [`error_over_time_plot`].
    pub error_over_time: Vec<f64>,
    /// Where the error comes from (`--budget`, on by default).
    #[serde(skip_serializing_if = "Option::is_none", flatten)]
    pub budget: Option<ErrorBudget>,
}

/// The error budget of one run, each part the space-time M-norm of a difference between two
/// runs relative to the reference's (so they bound the trajectory error by the triangle
/// inequality; they need not add up). Read with `projection_rel_error`, the floor below which
/// no run in this subspace can go:
/// - `galerkin_rel_error`: the same subspace with exact per-tet integration (one cluster per
///   tet), every step solved to [`BUDGET_TOL`]: what the subspace itself costs (buy modes);
/// - `cubature_rel_error`: the clustered run solved to [`BUDGET_TOL`] against that exact
///   run: what the clusters cost (buy clusters);
/// - `convergence_rel_error`: the run as configured against the same clusters solved to
///   [`BUDGET_TOL`]: what stopping at `solve.tol` / `solve.max_iters` costs (buy iterations).
#[derive(Debug, Clone, Serialize)]
pub struct ErrorBudget {
    pub galerkin_rel_error: f64,
    pub cubature_rel_error: f64,
    pub convergence_rel_error: f64,
    /// Steps of the two tightly solved runs that still stopped at [`BUDGET_MAX_ITERS`].
    pub galerkin_unconverged_steps: usize,
    pub converged_unconverged_steps: usize,
}

/// Stopping tolerance of the error budget's runs (relative to each step's own change).
pub const BUDGET_TOL: f64 = 1e-11;
/// Iteration cap of the error budget's runs.
pub const BUDGET_MAX_ITERS: usize = 500;

/// What `sweep` does besides the sweep itself.
#[derive(Debug, Clone, Copy, Default)]
pub struct SweepOptions<'a> {
    /// Store the full-space reference here and reuse it while the scene is unchanged.
    pub reference: Option<&'a std::path::Path>,
    /// Measure the error budget (two more runs per cluster count, one per mode count).
    pub budget: bool,
    /// The CROM model for `kinds` containing crom (default: the scene's `model` when its kind
    /// is crom), so that it can be compared with a neural `model` in one sweep.
    pub crom_model: Option<&'a std::path::Path>,
    /// The cluster rotation models to run each cluster count with (empty: the scene's
    /// `solve.cluster_rotations`), compared in one process on the same subspace and clusters.
    pub rotations: &'a [ClusterRotations],
    /// POD's added eigenmodes, instead of the scene's `subspace.vibration_modes`.
    pub vibration_modes: Option<usize>,
}

/// A reduced run's frames (secondary motion with a rig), timings and convergence.
pub(crate) struct ReducedRun {
    pub frames: Mat<f64>,
    pub step_seconds: Vec<f64>,
    pub setup_s: f64,
    pub iterations: usize,
    pub unconverged_steps: usize,
    pub dim: usize,
    pub clusters_used: usize,
}

/// Runs the scene's reduced integrator on `built` and `clusters` for `steps` steps, keeping
/// every frame: what `bench` and `tune` score against the full-space reference.
pub(crate) fn run_reduced(
    prep: &crate::body::Body,
    spec: &crate::scene::SceneSpec,
    built: &crate::scene::reduced::BuiltSubspace,
    clusters: &Clusters,
    steps: usize,
) -> Result<ReducedRun> {
    let t = Instant::now();
    let sim = prep.reduced_sim(built.basis.clone(), clusters, spec.sim_config())?;
    let setup_s = t.elapsed().as_secs_f64();
    let (dim, clusters_used) = (sim.dim(), sim.num_clusters());
    let mut sim = crate::run::Simulator::Reduced(Box::new(sim));
    record(
        &mut sim,
        3 * prep.mesh.num_vertices(),
        steps,
        setup_s,
        dim,
        clusters_used,
    )
}

/// Steps `sim` `steps` times, timing each step and keeping every frame of its secondary motion
/// (decoded outside the timed step): one loop for every integrator `bench` and `tune` score.
fn record(
    sim: &mut crate::run::Simulator,
    dofs: usize,
    steps: usize,
    setup_s: f64,
    dim: usize,
    clusters_used: usize,
) -> Result<ReducedRun> {
    let mut frames = Mat::<f64>::zeros(dofs, steps);
    let mut step_seconds = Vec::with_capacity(steps);
    let (mut iterations, mut unconverged_steps) = (0usize, 0usize);
    for s in 0..steps {
        let t = Instant::now();
        let stats = sim.step(crate::scene::SolveKind::Dynamic)?;
        step_seconds.push(t.elapsed().as_secs_f64());
        iterations += stats.iterations;
        unconverged_steps += usize::from(!stats.converged);
        let u = sim.secondary_displacement();
        frames
            .col_mut(s)
            .iter_mut()
            .zip(&u)
            .for_each(|(f, v)| *f = *v);
    }
    Ok(ReducedRun {
        frames,
        step_seconds,
        setup_s,
        iterations,
        unconverged_steps,
        dim,
        clusters_used,
    })
}

/// The budget of `run` from the subspace's exactly integrated, tightly solved run `galerkin`
/// and the same clusters solved tightly, `converged` ([`ErrorBudget`]).
fn error_budget(
    galerkin: &ReducedRun,
    converged: &ReducedRun,
    run: &ReducedRun,
    full: &Mat<f64>,
    dof_mass: &[f64],
) -> ErrorBudget {
    let of = |a: &Mat<f64>, b: &Mat<f64>| space_time_difference(a, b, full, dof_mass);
    ErrorBudget {
        galerkin_rel_error: of(&galerkin.frames, full),
        cubature_rel_error: of(&converged.frames, &galerkin.frames),
        convergence_rel_error: of(&run.frames, &converged.frames),
        galerkin_unconverged_steps: galerkin.unconverged_steps,
        converged_unconverged_steps: converged.unconverged_steps,
    }
}

/// Runs CROM's latent integrator for `steps` steps with `samples` sample clusters, keeping
/// every frame (decoded at full resolution outside the timed step).
pub(crate) fn run_latent(
    prep: &crate::body::Body,
    spec: &crate::scene::SceneSpec,
    model: &crate::crom::CromWeights,
    samples: usize,
    seed: u64,
    steps: usize,
) -> Result<(ReducedRun, crate::crom::scene::LatentBuild)> {
    let (sim, build) =
        crate::crom::scene::latent_sim(prep, model, samples, seed, spec.sim_config())?;
    let mut sim = crate::run::Simulator::Latent(Box::new(sim));
    let run = record(
        &mut sim,
        3 * prep.mesh.num_vertices(),
        steps,
        build.cubature_s + build.setup_s,
        build.latent,
        build.samples,
    )?;
    Ok((run, build))
}

/// Per step, ‖a_t − ref_t‖_M over the reference's RMS size (Σ_t ‖ref_t‖²_M / T)^½: the
/// curve whose mean square is the trajectory error's square, so the two read alike.
pub fn error_over_time(a: &Mat<f64>, reference: &Mat<f64>, dof_mass: &[f64]) -> Vec<f64> {
    let norm2 = |m: &Mat<f64>, b: Option<&Mat<f64>>, s: usize| -> f64 {
        (0..m.nrows())
            .map(|i| dof_mass[i] * (m[(i, s)] - b.map_or(0.0, |b| b[(i, s)])).powi(2))
            .sum()
    };
    let steps = reference.ncols();
    let rms2 = (0..steps).map(|s| norm2(reference, None, s)).sum::<f64>() / steps.max(1) as f64;
    (0..steps)
        .map(|s| match rms2 > 0.0 {
            true => (norm2(a, Some(reference), s) / rms2).sqrt(),
            false => 0.0,
        })
        .collect()
}

/// (Σ_t ‖a_t − b_t‖²_M / Σ_t ‖ref_t‖²_M)^½.
pub fn space_time_difference(
    a: &Mat<f64>,
    b: &Mat<f64>,
    reference: &Mat<f64>,
    dof_mass: &[f64],
) -> f64 {
    let (mut d, mut size) = (0.0, 0.0);
    for s in 0..reference.ncols() {
        for i in 0..reference.nrows() {
            d += dof_mass[i] * (a[(i, s)] - b[(i, s)]).powi(2);
            size += dof_mass[i] * reference[(i, s)].powi(2);
        }
    }
    if size > 0.0 { (d / size).sqrt() } else { 0.0 }
}

#[derive(Debug, Clone, Serialize)]
pub struct SweepReport {
    pub kinds: Vec<SubspaceKind>,
    /// With a rig the errors are those of the secondary motion alone (the rig's part is the
    /// same prescribed motion in both runs and would only dilute them).
    pub rigged: bool,
    pub steps: usize,
    pub vertices: usize,
    pub tets: usize,
    pub runs: Vec<SweepRun>,
    pub full_ms_per_step: f64,
    pub full_precompute_s: f64,
    /// Reference steps whose Newton solve did not meet its tolerance: errors measured against
    /// such a reference are measured against an approximation.
    pub reference_unconverged_steps: usize,
    /// Seconds of the full-space runs POD trained on (`subspace.snapshot_scenes`; 0 without):
    /// an offline cost, not in any run's `precompute_s`.
    pub pod_training_s: f64,
}

fn median_ms(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0) * 1e3
}

/// The largest per-frame relative M-norm error of `reduced` frames against `full` frames
/// (frames where the reference has not moved yet are skipped).
pub fn max_relative_error(full: &Mat<f64>, reduced: &Mat<f64>, dof_mass: &[f64]) -> f64 {
    let norms: Vec<f64> = (0..full.ncols())
        .map(|s| {
            (0..full.nrows())
                .map(|i| dof_mass[i] * full[(i, s)] * full[(i, s)])
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let top = norms.iter().copied().fold(0.0, f64::max);
    (0..full.ncols())
        .filter(|&s| norms[s] > 1e-9 * top)
        .map(|s| {
            let d: f64 = (0..full.nrows())
                .map(|i| dof_mass[i] * (reduced[(i, s)] - full[(i, s)]).powi(2))
                .sum();
            d.sqrt() / norms[s]
        })
        .fold(0.0, f64::max)
}

/// The space-time relative M-norm error of `reduced` frames against `full` frames.
pub fn trajectory_relative_error(full: &Mat<f64>, reduced: &Mat<f64>, dof_mass: &[f64]) -> f64 {
    space_time_difference(reduced, full, full, dof_mass)
}

/// The space-time relative M-norm error of the M-orthogonal projection of `full`'s frames onto
/// `basis` (by Pythagoras: ‖u‖²_M − cᵀM_r c with M_r c = BᵀMu). `mass_op` is the lumped vertex
/// mass operator whose per-DOF diagonal is `dof_mass`.
pub fn projection_relative_error(
    basis: &dyn crate::subspace::Subspace,
    mass_op: faer::sparse::SparseColMatRef<'_, usize, f64>,
    full: &Mat<f64>,
    dof_mass: &[f64],
) -> Result<f64> {
    let mass_r = basis.project_vertex_operator(mass_op);
    let (m_plus, _) = crate::linalg::dense::range_inverse(mass_r.as_ref(), mass_r.as_ref(), 1e-8)
        .ok_or_else(|| Error::Solver("the reduced mass vanishes".into()))?;
    let (mut err, mut size) = (0.0, 0.0);
    for s in 0..full.ncols() {
        let mu: Vec<f64> = (0..full.nrows())
            .map(|i| dof_mass[i] * full[(i, s)])
            .collect();
        let u2: f64 = (0..full.nrows()).map(|i| full[(i, s)] * mu[i]).sum();
        let btmu = faer::Col::<f64>::from_fn(basis.dim(), {
            let v = basis.apply_transpose(&mu);
            move |i| v[i]
        });
        let c = &m_plus * &btmu;
        let captured: f64 = c.iter().zip(btmu.iter()).map(|(a, b)| a * b).sum();
        err += (u2 - captured).max(0.0);
        size += u2;
    }
    Ok(if size > 0.0 { (err / size).sqrt() } else { 0.0 })
}

/// How many modes of `kind` give a subspace of dimension `dim` (skinning modes carry 12 each).
pub fn modes_for_dimension(kind: SubspaceKind, dim: usize) -> usize {
    match kind {
        SubspaceKind::Skinning | SubspaceKind::ShapeSpace => dim.div_ceil(12).max(1),
        _ => dim,
    }
}

/// Runs the sweep. The scene's `[subspace]` gives the seed, cache and model, and the kind
/// unless `kinds` lists several to compare; then each entry of `modes` is a *dimension* and
/// every kind gets the modes that reach it ([`modes_for_dimension`]; a neural field has its
/// own k). `solve` gives the steps, dt, tolerance and iteration cap of both integrators.
pub fn sweep(
    scene: &Scene,
    kinds: &[SubspaceKind],
    modes: &[usize],
    clusters: &[usize],
    options: &SweepOptions<'_>,
    mut progress: impl FnMut(&str),
) -> Result<SweepReport> {
    let (reference_cache, budget) = (options.reference, options.budget);
    let no_subspace = || Error::Scene {
        file: scene.file.clone(),
        msg: "bench needs a [subspace] section (its kind, seed and cache are used)".into(),
    };
    let overridden;
    let spec = match options.vibration_modes {
        None => &scene.spec,
        Some(v) => {
            let mut s = scene.spec.clone();
            s.subspace.as_mut().ok_or_else(no_subspace)?.vibration_modes = v;
            overridden = s;
            &overridden
        }
    };
    let sub = spec.subspace.as_ref().ok_or_else(no_subspace)?;
    if spec.solve.integrator != Integrator::Reduced {
        return Err(Error::Scene {
            file: scene.file.clone(),
            msg: "bench compares the reduced integrator: set solve.integrator = \"reduced\"".into(),
        });
    }
    if modes.is_empty() || clusters.is_empty() {
        return Err(Error::param(
            "bench",
            "give at least one mode and cluster count",
        ));
    }
    let kinds: Vec<SubspaceKind> = if kinds.is_empty() {
        vec![sub.kind]
    } else {
        kinds.to_vec()
    };
    let compare = kinds.len() > 1;
    // POD of complementary motion satisfies the rig constraint (its snapshots do), and
    // eigenmodes are built rig-orthogonal; neural fields are not.
    if spec.rig.is_some()
        && kinds.iter().any(|&k| {
            !matches!(
                k,
                SubspaceKind::Skinning | SubspaceKind::Displacement | SubspaceKind::Pod
            )
        })
    {
        return Err(Error::param(
            "kinds",
            "a rigged scene's secondary motion needs eigenmodes or POD",
        ));
    }
    if kinds.contains(&SubspaceKind::Neural) && sub.model.is_none() {
        return Err(Error::param(
            "kinds",
            "comparing a neural subspace needs `model` in the scene's [subspace]",
        ));
    }
    if kinds.contains(&SubspaceKind::ShapeSpace) && (sub.model.is_none() || sub.beta.is_none()) {
        return Err(Error::param(
            "kinds",
            "a shape-space subspace needs `model` and `beta` in the scene's [subspace]",
        ));
    }
    let crom_model = match (options.crom_model, sub.kind) {
        (Some(p), _) => Some(p.to_path_buf()),
        (None, SubspaceKind::Crom) => sub.model.clone(),
        (None, _) => None,
    };
    if kinds.contains(&SubspaceKind::Crom) && crom_model.is_none() {
        return Err(Error::param(
            "kinds",
            "comparing CROM needs --crom-model (or a scene whose [subspace] kind is crom)",
        ));
    }
    if sub.kind == SubspaceKind::Crom && kinds.contains(&SubspaceKind::Neural) {
        return Err(Error::param(
            "kinds",
            "neural reads the scene's `model`, which here is the CROM model: give the scene the \
             neural model and the CROM one with --crom-model",
        ));
    }
    if kinds.contains(&SubspaceKind::ShapeSpace) && kinds.contains(&SubspaceKind::Neural) {
        return Err(Error::param(
            "kinds",
            "neural and shape_space read the one `model` of the scene: compare them in two runs",
        ));
    }
    let prep = prepare(scene)?;
    let geom = ElementGeometry::new(&prep.mesh)?;
    let mass_op = vertex_mass_operator(
        &prep.mesh,
        &geom,
        &prep.materials.density(),
        MassKind::Lumped,
    );
    let dof_mass: Vec<f64> =
        mass::lumped_vertex_masses(&prep.mesh, &geom, &prep.materials.density())
            .iter()
            .flat_map(|&m| [m; 3])
            .collect();
    progress("full-space reference");
    let steps = spec.solve.steps;
    let reference = full_space_run_cached(&prep, spec, steps, reference_cache)?;
    let full = &reference.frames;
    let cache = sub.cache.as_ref().map(|c| scene.resolve(c));
    let mut tight = spec.clone();
    tight.solve.tol = BUDGET_TOL;
    tight.solve.max_iters = BUDGET_MAX_ITERS;
    let mut runs = Vec::new();
    let mut training: Option<Mat<f64>> = None;
    let mut pod_training_s = 0.0;
    for (&kind, &dim) in kinds.iter().flat_map(|k| modes.iter().map(move |m| (k, m))) {
        if kind == SubspaceKind::Crom {
            // A CROM model has its own r: one entry per cluster count, at the first mode entry.
            if dim != modes[0] {
                continue;
            }
            let path = crom_model.as_ref().expect("checked above");
            let model = crate::crom::load_model(path)?;
            progress("CROM latent projection of the reference (its floor)");
            let floor = crate::crom::scene::projection_floor(&prep, &model, full, &dof_mass)?;
            // The budget's Galerkin run: every tet sampled, every step solved tightly.
            let galerkin = match budget {
                true => {
                    progress("CROM, every tet sampled (error budget)");
                    let every = prep.mesh.num_tets();
                    Some(run_latent(&prep, &tight, &model, every, sub.seed, steps)?.0)
                }
                false => None,
            };
            for &r in clusters {
                progress(&format!(
                    "CROM, r = {}, {r} sample clusters",
                    model.latent_size()
                ));
                let (run, _) = run_latent(&prep, spec, &model, r, sub.seed, steps)?;
                let budget_errors = match &galerkin {
                    Some(g) => {
                        progress(&format!(
                            "CROM, {r} sample clusters, converged (error budget)"
                        ));
                        let converged = run_latent(&prep, &tight, &model, r, sub.seed, steps)?.0;
                        Some(error_budget(g, &converged, &run, full, &dof_mass))
                    }
                    None => None,
                };
                runs.push(SweepRun {
                    kind,
                    modes: model.latent_size(),
                    clusters: r,
                    cluster_rotations: spec.solve.cluster_rotations,
                    dim: run.dim,
                    clusters_used: run.clusters_used,
                    precompute_s: run.setup_s,
                    ms_per_step: median_ms(run.step_seconds),
                    max_rel_error: max_relative_error(full, &run.frames, &dof_mass),
                    trajectory_rel_error: trajectory_relative_error(full, &run.frames, &dof_mass),
                    error_over_time: error_over_time(&run.frames, full, &dof_mass),
                    projection_rel_error: floor,
                    mean_iterations: run.iterations as f64 / steps as f64,
                    unconverged_steps: run.unconverged_steps,
                    in_sample: false,
                    vibration_modes: 0,
                    budget: budget_errors,
                });
            }
            continue;
        }
        let m = match (compare, kind) {
            (_, SubspaceKind::Neural) => 0,
            (true, k) => modes_for_dimension(k, dim),
            (false, _) => dim,
        };
        progress(&format!("{kind:?}, {m} modes"));
        // POD's snapshots: the training scenes' runs when the scene names any (out of sample),
        // else the reference itself (in sample: a best case).
        if kind == SubspaceKind::Pod && training.is_none() && !sub.snapshot_scenes.is_empty() {
            progress("POD training runs");
            let runs = training_snapshots(&prep, &sub.snapshot_scenes, cache.as_deref())?;
            pod_training_s = runs.seconds;
            training = Some(runs.frames);
        }
        let snapshots = training.as_ref().unwrap_or(full);
        let built = build_subspace(
            &prep,
            spec,
            kind,
            m,
            cache.as_deref(),
            Some(snapshots),
            steps,
        )?;
        let projection =
            projection_relative_error(built.basis.as_ref(), mass_op.as_ref(), full, &dof_mass)?;
        // The Galerkin solution of this subspace: exact per-tet integration, solved tightly.
        let galerkin = match budget {
            true => {
                progress(&format!("{m} modes, exact integration (error budget)"));
                let per_tet = Clusters::per_tet(prep.mesh.num_tets());
                Some(run_reduced(&prep, &tight, &built, &per_tet, steps)?)
            }
            false => None,
        };
        let rotations = match options.rotations {
            [] => vec![spec.solve.cluster_rotations],
            given => given.to_vec(),
        };
        for &r in clusters {
            let t = Instant::now();
            let cl = build_clusters(&prep, &built, r, sub.seed)?;
            let clustering_s = t.elapsed().as_secs_f64();
            for &rotation in &rotations {
                progress(&format!("{m} modes, {r} clusters, {rotation:?} rotations"));
                let (mut config, mut tight_config) = (spec.clone(), tight.clone());
                config.solve.cluster_rotations = rotation;
                tight_config.solve.cluster_rotations = rotation;
                let run = run_reduced(&prep, &config, &built, &cl, steps)?;
                let budget_errors = match &galerkin {
                    Some(g) => {
                        progress(&format!(
                            "{m} modes, {r} clusters, {rotation:?} rotations, converged (error budget)"
                        ));
                        let converged = run_reduced(&prep, &tight_config, &built, &cl, steps)?;
                        Some(error_budget(g, &converged, &run, full, &dof_mass))
                    }
                    None => None,
                };
                runs.push(SweepRun {
                    kind,
                    // A neural field brings its own k.
                    modes: if kind == SubspaceKind::Neural {
                        built.basis.dim()
                    } else {
                        m
                    },
                    clusters: r,
                    cluster_rotations: rotation,
                    dim: run.dim,
                    clusters_used: run.clusters_used,
                    precompute_s: built.seconds + clustering_s + run.setup_s,
                    ms_per_step: median_ms(run.step_seconds),
                    max_rel_error: max_relative_error(full, &run.frames, &dof_mass),
                    trajectory_rel_error: trajectory_relative_error(full, &run.frames, &dof_mass),
                    error_over_time: error_over_time(&run.frames, full, &dof_mass),
                    projection_rel_error: projection,
                    mean_iterations: run.iterations as f64 / steps as f64,
                    unconverged_steps: run.unconverged_steps,
                    in_sample: kind == SubspaceKind::Pod && sub.snapshot_scenes.is_empty(),
                    vibration_modes: match kind {
                        SubspaceKind::Pod => sub.vibration_modes,
                        _ => 0,
                    },
                    budget: budget_errors,
                });
            }
        }
    }
    Ok(SweepReport {
        kinds,
        rigged: prep.rig.is_some(),
        steps,
        vertices: prep.mesh.num_vertices(),
        tets: prep.mesh.num_tets(),
        runs,
        full_ms_per_step: median_ms(reference.step_seconds),
        full_precompute_s: reference.setup_s,
        reference_unconverged_steps: reference.unconverged_steps,
        pod_training_s,
    })
}

/// Error against time per step, one line per mode count (the Pareto front is the lower left).
pub fn pareto_plot(report: &SweepReport, path: &std::path::Path) -> Result<()> {
    let mut lines: Vec<(SubspaceKind, usize, ClusterRotations)> = Vec::new();
    for r in &report.runs {
        if !lines.contains(&(r.kind, r.modes, r.cluster_rotations)) {
            lines.push((r.kind, r.modes, r.cluster_rotations));
        }
    }
    let several = report.kinds.len() > 1;
    let rotations = lines.iter().any(|l| l.2 != lines[0].2);
    let names: Vec<String> = lines
        .iter()
        .map(|(k, m, rot)| {
            let name = match several {
                true => format!("{k:?} {m}"),
                false => format!("{m} modes"),
            };
            match rotations {
                true => format!("{name}, {rot:?} rotations"),
                false => name,
            }
        })
        .collect();
    let points: Vec<Vec<(f64, f64)>> = lines
        .iter()
        .map(|&(k, m, rot)| {
            let mut p: Vec<(f64, f64)> = report
                .runs
                .iter()
                .filter(|r| {
                    r.kind == k
                        && r.modes == m
                        && r.cluster_rotations == rot
                        && r.max_rel_error > 0.0
                })
                .map(|r| (r.ms_per_step, r.max_rel_error.log10()))
                .collect();
            p.sort_by(|a, b| a.0.total_cmp(&b.0));
            p
        })
        .collect();
    let curves: Vec<(String, Vec<(f64, f64)>)> = names.into_iter().zip(points).collect();
    crate::plot::line_plot_curves(
        path,
        "romflex bench: error against run time (clusters vary along each line)",
        "ms per step",
        "log10 max relative error",
        &curves,
    )
}

/// Error over time, one line per kind and mode count at its largest cluster count, against
/// the step number.
pub fn error_over_time_plot(report: &SweepReport, path: &std::path::Path) -> Result<()> {
    let mut best: Vec<&SweepRun> = Vec::new();
    for r in &report.runs {
        match best.iter_mut().find(|b| {
            b.kind == r.kind && b.modes == r.modes && b.cluster_rotations == r.cluster_rotations
        }) {
            Some(b) if b.clusters < r.clusters => *b = r,
            Some(_) => {}
            None => best.push(r),
        }
    }
    let names: Vec<String> = best
        .iter()
        .map(|r| {
            format!(
                "{:?} {} modes, {} clusters, {:?} rotations",
                r.kind, r.modes, r.clusters, r.cluster_rotations
            )
        })
        .collect();
    let points: Vec<Vec<(f64, f64)>> = best
        .iter()
        .map(|r| {
            let e = r.error_over_time.iter().enumerate();
            e.map(|(s, &e)| ((s + 1) as f64, e)).collect()
        })
        .collect();
    let curves: Vec<(String, Vec<(f64, f64)>)> = names.into_iter().zip(points).collect();
    crate::plot::line_plot_curves(
        path,
        "romflex bench: error against full space over time (most clusters of each line)",
        "step",
        "error / RMS of the full-space motion",
        &curves,
    )
}
