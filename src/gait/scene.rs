//! `romflex optimize`: a scene's walker, CMA-ES with a checkpoint of the best gait after every
//! generation, then the best gait's frames, its centre-of-mass path and the objective per
//! generation plotted.

use super::{GaitSpace, GenerationRecord, OptimizeOptions, Rollout, Walker, optimize};
use crate::actuation::Signal;
use crate::error::{Error, Result};
use crate::output::FrameWriter;
use crate::plot::line_plot_curves;
use crate::run::{Simulator, build_simulator};
use crate::scene::{Scene, prepare};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A scene's walker, with what it was built from.
pub struct SceneWalker {
    pub walker: Walker,
    pub space: GaitSpace,
    pub body: crate::body::Body,
    /// The scene's own signal (its `[actuation]` sinusoids or gait file).
    pub signal: Signal,
    pub precompute_s: f64,
    /// The body's length along the forward direction.
    pub body_length: f64,
}

/// Builds the walker of an actuated scene with a `[gait]` section.
pub fn scene_walker(scene: &Scene) -> Result<SceneWalker> {
    let t0 = Instant::now();
    let spec = &scene.spec;
    let gait = spec
        .gait
        .as_ref()
        .ok_or_else(|| Error::param("gait", "the scene has no [gait] section"))?;
    let body = prepare(scene)?;
    let signal = body
        .actuation
        .as_ref()
        .ok_or_else(|| Error::param("actuation", "the scene has no [actuation] section"))?
        .signal
        .clone();
    let (sim, _) = build_simulator(scene, &body)?;
    let Simulator::Reduced(sim) = sim else {
        return Err(Error::param(
            "solve.integrator",
            "gaits are optimized in the reduced integrator",
        ));
    };
    let up = match &body.contact {
        Some(c) => c.plane.normal,
        None => spec.solve.gravity.map(|g| -g),
    };
    let mut walker = Walker::new(
        &body.mesh,
        &body.materials.density(),
        *sim,
        gait.direction,
        up,
        gait.steps.unwrap_or(spec.solve.steps),
    )?;
    walker.lateral_penalty = gait.lateral_penalty;
    Ok(SceneWalker {
        space: GaitSpace {
            modes: walker.num_modes(),
            period: gait.period_range,
        },
        body_length: Walker::length_along(&body.mesh, gait.direction),
        walker,
        body,
        signal,
        precompute_s: t0.elapsed().as_secs_f64(),
    })
}

/// What `romflex optimize` did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SceneOptimizeReport {
    pub vertices: usize,
    pub tets: usize,
    pub modes: usize,
    pub steps: usize,
    pub dt: f64,
    pub precompute_s: f64,
    /// The scene's own signal, scored before the search.
    pub initial: RolloutSummary,
    pub best: RolloutSummary,
    pub best_signal: Signal,
    pub generations: Vec<GenerationRecord>,
    pub evaluations: usize,
    pub search_s: f64,
    pub body_length: f64,
    pub output_dir: PathBuf,
    pub files: Vec<PathBuf>,
}

/// A rollout without its path.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RolloutSummary {
    pub objective: f64,
    pub displacement: f64,
    pub lateral: f64,
    pub body_lengths: f64,
    pub alignment: f64,
    pub unconverged_steps: usize,
    pub ms_per_step: f64,
}

impl RolloutSummary {
    fn of(r: &Rollout, body_length: f64) -> Self {
        RolloutSummary {
            objective: r.objective,
            displacement: r.displacement,
            lateral: r.lateral,
            body_lengths: r.displacement / body_length,
            alignment: r.alignment,
            unconverged_steps: r.unconverged_steps,
            ms_per_step: 1e3 * r.seconds / (r.com.len() - 1).max(1) as f64,
        }
    }
}

/// Optimizes the scene's gait. `each` sees every generation (progress); the best signal is
/// written to `<output.dir>/gait.json` after every generation (a checkpoint a scene can load
/// with `actuation.gait`), and at the end the best rollout's frames, `com_path.png`,
/// `objective.png` and `optimize.json`.
pub fn optimize_scene(
    scene: &Scene,
    opts: &OptimizeOptions,
    mut each: impl FnMut(&GenerationRecord),
) -> Result<SceneOptimizeReport> {
    let sw = scene_walker(scene)?;
    let spec = &scene.spec;
    let dir = spec.output.dir.clone();
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let checkpoint = dir.join("gait.json");
    let initial = sw.walker.rollout(&sw.signal)?;
    let t = Instant::now();
    let report = optimize(&sw.walker, &sw.space, opts, |rec, best| {
        each(rec);
        write_signal(&checkpoint, best)
    })?;
    let search_s = t.elapsed().as_secs_f64();
    // Keep the scene's own signal when the search found nothing better.
    let (best_signal, best) = {
        let found = sw.walker.rollout(&report.best_signal)?;
        if found.objective >= initial.objective {
            (report.best_signal.clone(), found)
        } else {
            (sw.signal.clone(), initial.clone())
        }
    };
    write_signal(&checkpoint, &best_signal)?;
    let mut files = vec![checkpoint];
    files.extend(write_best(
        scene,
        &sw,
        &best_signal,
        &best,
        &report.generations,
    )?);
    let out = SceneOptimizeReport {
        vertices: sw.body.mesh.num_vertices(),
        tets: sw.body.mesh.num_tets(),
        modes: sw.space.modes,
        steps: sw.walker.steps,
        dt: spec.solve.dt,
        precompute_s: sw.precompute_s,
        initial: RolloutSummary::of(&initial, sw.body_length),
        best: RolloutSummary::of(&best, sw.body_length),
        best_signal,
        generations: report.generations,
        evaluations: report.evaluations,
        search_s,
        body_length: sw.body_length,
        output_dir: dir.clone(),
        files,
    };
    let path = dir.join("optimize.json");
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&out).expect("report serializes"),
    )
    .map_err(|e| Error::io(&path, e))?;
    Ok(out)
}

fn write_signal(path: &Path, signal: &Signal) -> Result<()> {
    std::fs::write(
        path,
        serde_json::to_string_pretty(signal).expect("signal serializes"),
    )
    .map_err(|e| Error::io(path, e))
}

/// The best rollout's frames (the scene's formats, every `output.every` steps), its centre of
/// mass path and the objective per generation.
fn write_best(
    scene: &Scene,
    sw: &SceneWalker,
    signal: &Signal,
    best: &Rollout,
    generations: &[GenerationRecord],
) -> Result<Vec<PathBuf>> {
    let spec = &scene.spec;
    let dir = &spec.output.dir;
    let mesh = &sw.body.mesh;
    let mut writer = FrameWriter::new(
        dir,
        &spec.output.formats,
        mesh,
        sw.body.materials.youngs(),
        sw.body.labels.clone(),
    )?;
    let every = spec.output.every;
    let steps = sw.walker.steps;
    let rest: Vec<f64> = mesh.vertices.iter().flatten().copied().collect();
    writer.write(mesh, 0.0, &rest, &vec![0.0; rest.len()])?;
    let mut observe = |step: usize, sim: &crate::sim::ReducedSim| -> Result<()> {
        if step.is_multiple_of(every) || step == steps {
            writer.write(mesh, sim.time, &sim.positions(), &sim.velocities())?;
        }
        Ok(())
    };
    sw.walker.rollout_observed(signal, Some(&mut observe))?;
    let mut files = writer.finish()?;
    let h = spec.solve.dt;
    let d = sw.walker.direction;
    let side = sw.walker.up.cross(&d);
    let start = best.com[0];
    let along = |c: &[f64; 3], axis: &nalgebra::Vector3<f64>| {
        (0..3).map(|i| (c[i] - start[i]) * axis[i]).sum::<f64>()
    };
    let com_png = dir.join("com_path.png");
    line_plot_curves(
        &com_png,
        "Centre of mass of the best gait",
        "time (s)",
        "displacement (m)",
        &[
            (
                "forward".into(),
                best.com
                    .iter()
                    .enumerate()
                    .map(|(i, c)| (i as f64 * h, along(c, &d)))
                    .collect(),
            ),
            (
                "sideways".into(),
                best.com
                    .iter()
                    .enumerate()
                    .map(|(i, c)| (i as f64 * h, along(c, &side)))
                    .collect(),
            ),
            (
                "up".into(),
                best.com
                    .iter()
                    .enumerate()
                    .map(|(i, c)| (i as f64 * h, along(c, &sw.walker.up)))
                    .collect(),
            ),
        ],
    )?;
    files.push(com_png);
    if !generations.is_empty() {
        let obj_png = dir.join("objective.png");
        line_plot_curves(
            &obj_png,
            "CMA-ES: objective per generation",
            "generation",
            "forward travel × alignment (m)",
            &[
                (
                    "best of generation".into(),
                    generations
                        .iter()
                        .map(|g| (g.generation as f64, g.best))
                        .collect(),
                ),
                (
                    "best so far".into(),
                    generations
                        .iter()
                        .map(|g| (g.generation as f64, g.best_so_far))
                        .collect(),
                ),
            ],
        )?;
        files.push(obj_png);
    }
    Ok(files)
}
