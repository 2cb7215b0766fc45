//! Runs a scene with the full-space reference integrator, writing frames and timing each phase.

use crate::error::Result;
use crate::output::FrameWriter;
use crate::scene::{Scene, SolveKind, prepare};
use crate::sim::{FullSpaceSim, StepStats};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Clone, Serialize)]
pub struct Seconds {
    pub precompute: f64,
    pub total: f64,
    pub per_step_median: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    pub steps: usize,
    pub seconds: Seconds,
    pub output_dir: PathBuf,
    pub frames: usize,
    pub vertices: usize,
    pub tets: usize,
    pub newton_iterations: usize,
    pub unconverged_steps: usize,
    pub warnings: Vec<String>,
}

/// What an observer sees after each step (and once before the first, at step 0).
pub struct StepView<'a> {
    pub step: usize,
    pub time: f64,
    pub sim: &'a FullSpaceSim,
}

/// Runs `scene`; `observe` is called at step 0 and after every step; `progress` gets the step
/// count once and then one tick per step.
pub fn run_scene(
    scene: &Scene,
    mut observe: impl FnMut(StepView),
    progress: &indicatif::ProgressBar,
) -> Result<RunReport> {
    let t0 = Instant::now();
    let spec = &scene.spec;
    let prep = prepare(scene)?;
    let mut sim = prep.full_space_sim(spec)?;
    let mut writer = FrameWriter::new(
        &spec.output.dir,
        &spec.output.formats,
        &prep.mesh,
        prep.materials.youngs(),
        prep.labels.clone(),
    )?;
    let precompute = t0.elapsed().as_secs_f64();

    let steps = match spec.solve.kind {
        SolveKind::Dynamic => spec.solve.steps,
        SolveKind::Static => 1,
    };
    progress.set_length(steps as u64);
    writer.write(&prep.mesh, 0.0, &sim.x, &sim.v)?;
    observe(StepView {
        step: 0,
        time: 0.0,
        sim: &sim,
    });
    let mut step_times = Vec::with_capacity(steps);
    let mut newton_iterations = 0;
    let mut unconverged = 0;
    for step in 1..=steps {
        let ts = Instant::now();
        let stats: StepStats = match spec.solve.kind {
            SolveKind::Dynamic => sim.step()?,
            SolveKind::Static => sim.solve_static()?,
        };
        step_times.push(ts.elapsed().as_secs_f64());
        newton_iterations += stats.newton_iters;
        unconverged += usize::from(!stats.converged);
        if step % spec.output.every == 0 || step == steps {
            writer.write(&prep.mesh, sim.time, &sim.x, &sim.v)?;
        }
        observe(StepView {
            step,
            time: sim.time,
            sim: &sim,
        });
        progress.inc(1);
    }
    progress.finish_and_clear();
    step_times.sort_by(f64::total_cmp);
    let mut warnings = prep.validation.warnings.clone();
    if unconverged > 0 {
        warnings.push(format!(
            "{unconverged} steps stopped at the Newton iteration cap before converging"
        ));
    }
    Ok(RunReport {
        steps,
        seconds: Seconds {
            precompute,
            total: t0.elapsed().as_secs_f64(),
            per_step_median: step_times.get(step_times.len() / 2).copied().unwrap_or(0.0),
        },
        output_dir: writer.dir().to_path_buf(),
        frames: writer.frames_written(),
        vertices: prep.mesh.num_vertices(),
        tets: prep.mesh.num_tets(),
        newton_iterations,
        unconverged_steps: unconverged,
        warnings,
    })
}
