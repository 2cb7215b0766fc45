//! `romflex tune`: the cheapest eigenmode subspace (mode and cluster counts) whose trajectory
//! error against a scene's full-space reference meets a target, so users need not guess them.
//!
//! The search is coarse to fine over fixed grids. First the modes: each mode count is tried
//! with the most clusters (the cubature's best), in increasing order, until one meets the
//! target; that count and the next two larger ones remain. Then the clusters: for each of those
//! mode counts, increasing cluster counts until one meets the target. The cheapest feasible
//! setting wins. One eigensolve serves every mode count: a basis of m modes is the first m
//! eigenpairs of the largest one (`Modes::truncated`).
//!
//! "Cheapest" is the step's work model, mean iterations × k·r + k² for k reduced coordinates
//! and r clusters (an iteration costs O(k·r), the global step O(k²); see `sim::reduced`).
//! Measured milliseconds are reported as well, and `--budget-ms` filters on them, but they are
//! not used to rank: ranking on timings would make the choice depend on the machine's load.

use crate::bench::space_time_difference;
use crate::body::{Body, BuiltSubspace};
use crate::error::{Error, Result};
use crate::scene::reduced::full_space_run_cached;
use crate::scene::{ModeCount, Scene, SceneSpec, SubspaceKind, prepare};
use crate::subspace::{ModeKind, Modes, Subspace};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// Mode counts the search tries.
pub const MODE_GRID: [usize; 8] = [4, 8, 12, 16, 24, 32, 48, 64];
/// Cluster counts the search tries (those above the tet count are left out).
pub const CLUSTER_GRID: [usize; 7] = [25, 50, 100, 200, 400, 800, 1600];

/// One evaluated setting.
#[derive(Debug, Clone, Serialize)]
pub struct Candidate {
    pub modes: usize,
    pub clusters: usize,
    pub dim: usize,
    pub clusters_used: usize,
    pub trajectory_rel_error: f64,
    pub ms_per_step: f64,
    pub mean_iterations: f64,
    /// The step's work model: mean iterations × dim × clusters_used + dim².
    pub cost: f64,
    pub unconverged_steps: usize,
}

impl Candidate {
    fn meets(&self, target: f64, budget_ms: Option<f64>) -> bool {
        self.trajectory_rel_error <= target
            && self.unconverged_steps == 0
            && budget_ms.is_none_or(|b| self.ms_per_step <= b)
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct TuneReport {
    pub target_error: f64,
    pub budget_ms: Option<f64>,
    pub kind: SubspaceKind,
    pub steps: usize,
    /// The cheapest setting meeting the target (None: no setting of the grids does).
    pub chosen: Option<Candidate>,
    /// Every setting the search ran, in the order it ran them.
    pub evaluated: Vec<Candidate>,
    pub reference_s: f64,
    pub eigensolve_s: f64,
    /// The search's own cost (its reduced runs and clusterings), the reference excluded.
    pub search_s: f64,
    /// With `--exhaustive`: the best of every grid setting, and the chosen one's cost over it.
    pub exhaustive_best: Option<Candidate>,
    pub exhaustive_settings: usize,
    pub exhaustive_s: Option<f64>,
    pub cost_ratio_to_exhaustive: Option<f64>,
    /// The chosen `[subspace]` as scene text.
    pub snippet: Option<String>,
}

/// The coarse-to-fine search over `modes` × `clusters` (both increasing) for the cheapest
/// setting meeting `target` (and `budget_ms`); `evaluate` runs one setting. Returns the chosen
/// setting and every evaluated one in order.
pub fn search(
    modes: &[usize],
    clusters: &[usize],
    target: f64,
    budget_ms: Option<f64>,
    mut evaluate: impl FnMut(usize, usize) -> Result<Candidate>,
) -> Result<(Option<Candidate>, Vec<Candidate>)> {
    // Each setting runs once; `order` keeps the runs in the order they were made.
    let mut seen: BTreeMap<(usize, usize), Candidate> = BTreeMap::new();
    let mut order: Vec<Candidate> = Vec::new();
    let mut eval = |m: usize, c: usize| -> Result<Candidate> {
        if let Some(x) = seen.get(&(m, c)) {
            return Ok(x.clone());
        }
        let x = evaluate(m, c)?;
        seen.insert((m, c), x.clone());
        order.push(x.clone());
        Ok(x)
    };
    let Some(&c_max) = clusters.last() else {
        return Err(Error::param("clusters", "no cluster count to try"));
    };
    let mut first = None;
    for (i, &m) in modes.iter().enumerate() {
        if eval(m, c_max)?.meets(target, None) {
            first = Some(i);
            break;
        }
    }
    let Some(first) = first else {
        return Ok((None, order));
    };
    let mut best: Option<Candidate> = None;
    for &m in modes.iter().skip(first).take(3) {
        for &c in clusters {
            let x = eval(m, c)?;
            if x.meets(target, budget_ms) {
                if best.as_ref().is_none_or(|b| x.cost < b.cost) {
                    best = Some(x);
                }
                break;
            }
        }
    }
    Ok((best, order))
}

/// The first `m` eigenpairs of `modes` (sorted by eigenvalue, as the solver returns them).
fn truncate(modes: &Modes, m: usize) -> Modes {
    let p = &modes.pairs;
    Modes::from_stored(
        modes.kind,
        p.values[..m].to_vec(),
        p.vectors.subcols(0, m).to_owned(),
        p.residuals[..m].to_vec(),
        p.shift,
        &modes.dofs.free_vertices,
        modes.dofs.free_index.len(),
    )
}

/// Runs the search on `scene` (an eigenmode subspace kind), optionally also every grid setting.
pub fn tune(
    scene: &Scene,
    target: f64,
    budget_ms: Option<f64>,
    reference: Option<&Path>,
    exhaustive: bool,
    mut progress: impl FnMut(&str),
) -> Result<TuneReport> {
    if !(target.is_finite() && target > 0.0) {
        return Err(Error::param(
            "target-error",
            format!("must be positive, got {target}"),
        ));
    }
    let spec = &scene.spec;
    let kind = spec
        .subspace
        .as_ref()
        .map(|s| s.kind)
        .ok_or_else(|| Error::param("subspace", "the scene has no [subspace] to tune"))?;
    let mode_kind = match kind {
        SubspaceKind::Skinning => ModeKind::Skinning,
        SubspaceKind::Displacement => ModeKind::Displacement,
        _ => {
            return Err(Error::param(
                "subspace.kind",
                "tune chooses eigenmode subspaces (skinning or displacement)",
            ));
        }
    };
    let body = prepare(scene)?;
    let steps = spec.solve.steps;
    progress("full-space reference");
    let t0 = Instant::now();
    let reference_run = full_space_run_cached(&body, spec, steps, reference)?;
    let reference_s = t0.elapsed().as_secs_f64();
    let dof_mass = body.dof_mass()?;
    let clusters: Vec<usize> = CLUSTER_GRID
        .iter()
        .copied()
        .filter(|&c| c <= body.mesh.num_tets())
        .collect();
    if clusters.is_empty() {
        return Err(Error::param("mesh", "too few tets to cluster"));
    }
    progress("eigenmodes");
    let t0 = Instant::now();
    // The largest grid count the mesh allows (a small mesh has fewer modes than the grid).
    let mut largest = None;
    for &m in MODE_GRID.iter().rev() {
        match body.modes(mode_kind, m, spec.solve.mass, None) {
            Ok((modes, _)) => {
                largest = Some(modes);
                break;
            }
            Err(Error::InvalidParameter { name, .. }) if name == "modes" => continue,
            Err(e) => return Err(e),
        }
    }
    let largest =
        largest.ok_or_else(|| Error::param("modes", "the mesh has too few modes to tune"))?;
    let m_max = largest.pairs.values.len();
    let mode_grid: Vec<usize> = MODE_GRID.iter().copied().filter(|&m| m <= m_max).collect();
    let eigensolve_s = t0.elapsed().as_secs_f64();
    let seed = spec.subspace.as_ref().map_or(0, |s| s.seed);
    let mut evaluate = |m: usize, c: usize| -> Result<Candidate> {
        progress(&format!("{m} modes, {c} clusters"));
        let modes = truncate(&largest, m);
        let n = body.mesh.num_vertices();
        let (features, feature_dim) = modes.cluster_features(n);
        let basis: Arc<dyn Subspace> = match mode_kind {
            ModeKind::Skinning => Arc::new(modes.skinning_basis(&body.mesh)),
            ModeKind::Displacement => Arc::new(modes.displacement_basis(n)),
        };
        let built = BuiltSubspace {
            basis,
            features,
            feature_dim,
            seconds: 0.0,
            from_cache: false,
        };
        run_setting(
            &body,
            spec,
            &built,
            m,
            c,
            seed,
            steps,
            &reference_run.frames,
            &dof_mass,
        )
    };
    let t0 = Instant::now();
    let (chosen, evaluated) = search(&mode_grid, &clusters, target, budget_ms, &mut evaluate)?;
    let search_s = t0.elapsed().as_secs_f64();
    let (mut exhaustive_best, mut exhaustive_s, mut ratio, mut count) = (None, None, None, 0);
    if exhaustive {
        let t0 = Instant::now();
        let mut best: Option<Candidate> = None;
        for &m in &mode_grid {
            for &c in &clusters {
                let x = match evaluated.iter().find(|e| e.modes == m && e.clusters == c) {
                    Some(e) => e.clone(),
                    None => evaluate(m, c)?,
                };
                count += 1;
                if x.meets(target, budget_ms) && best.as_ref().is_none_or(|b| x.cost < b.cost) {
                    best = Some(x);
                }
            }
        }
        exhaustive_s = Some(t0.elapsed().as_secs_f64());
        ratio = match (&chosen, &best) {
            (Some(a), Some(b)) => Some(a.cost / b.cost),
            _ => None,
        };
        exhaustive_best = best;
    }
    let snippet = chosen.as_ref().map(|c| {
        format!(
            "[subspace]\nkind = \"{}\"\nmodes = {}\nclusters = {}\n",
            match mode_kind {
                ModeKind::Skinning => "skinning",
                ModeKind::Displacement => "displacement",
            },
            c.modes,
            c.clusters
        )
    });
    Ok(TuneReport {
        target_error: target,
        budget_ms,
        kind,
        steps,
        chosen,
        evaluated,
        reference_s,
        eigensolve_s,
        search_s,
        exhaustive_best,
        exhaustive_settings: count,
        exhaustive_s,
        cost_ratio_to_exhaustive: ratio,
        snippet,
    })
}

#[allow(clippy::too_many_arguments)]
fn run_setting(
    body: &Body,
    spec: &SceneSpec,
    built: &BuiltSubspace,
    modes: usize,
    clusters: usize,
    seed: u64,
    steps: usize,
    reference: &faer::Mat<f64>,
    dof_mass: &[f64],
) -> Result<Candidate> {
    let cl = body.clusters(built, clusters, seed)?;
    let run = crate::bench::run_reduced(body, spec, built, &cl, steps)?;
    let mut times = run.step_seconds.clone();
    times.sort_by(f64::total_cmp);
    let mean_iterations = run.iterations as f64 / steps.max(1) as f64;
    let (k, r) = (run.dim as f64, run.clusters_used as f64);
    Ok(Candidate {
        modes,
        clusters,
        dim: run.dim,
        clusters_used: run.clusters_used,
        trajectory_rel_error: space_time_difference(&run.frames, reference, reference, dof_mass),
        ms_per_step: 1e3 * times.get(steps / 2).copied().unwrap_or(0.0),
        mean_iterations,
        cost: mean_iterations * k * r + k * k,
        unconverged_steps: run.unconverged_steps,
    })
}

/// `modes = "auto"`: the reference's length when `tune_steps` is not given, and the default
/// target. A short reference keeps the choice cheap next to the run it serves; a scene whose
/// hard part comes late should give `tune_steps`.
pub const AUTO_STEPS: usize = 60;
pub const AUTO_TARGET: f64 = 0.05;

/// What `modes = "auto"` chose, and what choosing cost.
#[derive(Debug, Clone, Serialize)]
pub struct AutoChoice {
    pub modes: usize,
    pub clusters: usize,
    pub target_error: f64,
    /// The chosen setting's error on the reference.
    pub trajectory_rel_error: f64,
    pub reference_steps: usize,
    pub settings_tried: usize,
    /// Reference, eigensolve and search together.
    pub seconds: f64,
}

/// The scene with `modes = "auto"` replaced by [`tune`]'s choice on a reference of
/// `tune_steps` steps (None when the scene names its modes). No setting of the grids meeting
/// the target is an error that gives the best error reached.
pub fn resolve_auto(
    scene: &Scene,
    progress: impl FnMut(&str),
) -> Result<Option<(Scene, AutoChoice)>> {
    let Some(sub) = scene
        .spec
        .subspace
        .as_ref()
        .filter(|s| s.modes == ModeCount::Auto)
    else {
        return Ok(None);
    };
    let t0 = Instant::now();
    let target = sub.target_error.unwrap_or(AUTO_TARGET);
    let mut short = scene.clone();
    let steps = sub
        .tune_steps
        .unwrap_or(AUTO_STEPS)
        .min(scene.spec.solve.steps);
    short.spec.solve.steps = steps;
    let report = tune(&short, target, sub.budget_ms, None, false, progress)?;
    let chosen = report.chosen.ok_or_else(|| {
        let best = report
            .evaluated
            .iter()
            .map(|c| c.trajectory_rel_error)
            .fold(f64::INFINITY, f64::min);
        Error::param(
            "subspace.target_error",
            format!(
                "no grid setting meets {target} (best {best:.3} with {} modes); raise the target",
                MODE_GRID[MODE_GRID.len() - 1]
            ),
        )
    })?;
    let mut resolved = scene.clone();
    let s = resolved.spec.subspace.as_mut().expect("checked above");
    s.modes = ModeCount::Count(chosen.modes);
    s.clusters = chosen.clusters;
    s.target_error = None;
    s.budget_ms = None;
    s.tune_steps = None;
    Ok(Some((
        resolved,
        AutoChoice {
            modes: chosen.modes,
            clusters: chosen.clusters,
            target_error: target,
            trajectory_rel_error: chosen.trajectory_rel_error,
            reference_steps: steps,
            settings_tried: report.evaluated.len(),
            seconds: t0.elapsed().as_secs_f64(),
        },
    )))
}
