//! Runs a scene with the integrator it names (full-space reference or reduced), writing frames
//! and timing each phase.

use crate::body::{Body, BuiltSubspace};
use crate::cubature::Clusters;
use crate::error::{Error, Result};
use crate::output::{FrameWriter, Surface};
use crate::rig::playback::RigPlayback;
use crate::scene::reduced::{build_clusters, build_subspace};
use crate::scene::{Integrator, Scene, SceneSpec, SolveKind, SubspaceKind, prepare};
use crate::sim::mixed::MixedSim;
use crate::sim::{FullSpaceSim, ReducedSim};
use serde::Serialize;
use std::borrow::Cow;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Clone, Serialize)]
pub struct Seconds {
    pub precompute: f64,
    pub total: f64,
    pub per_step_median: f64,
}

/// What the reduced integrator's precompute built, and how long each part took.
#[derive(Debug, Clone, Serialize)]
pub struct SubspaceReport {
    pub kind: crate::scene::SubspaceKind,
    pub dim: usize,
    pub clusters: usize,
    pub from_cache: bool,
    pub subspace_s: f64,
    pub clusters_s: f64,
    pub reduced_matrices_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    pub integrator: Integrator,
    pub steps: usize,
    pub seconds: Seconds,
    pub output_dir: PathBuf,
    pub frames: usize,
    pub vertices: usize,
    pub tets: usize,
    /// Newton iterations (full) or local-global iterations (reduced), summed over steps.
    pub iterations: usize,
    pub unconverged_steps: usize,
    pub subspace: Option<SubspaceReport>,
    /// What `modes = "auto"` chose (its cost is not in `seconds`).
    pub auto_subspace: Option<crate::tune::AutoChoice>,
    pub rig: Option<RigReport>,
    pub warnings: Vec<String>,
}

/// The scene's rig: bones, whether secondary motion was simulated, and its preparation time
/// (weights carried to the mesh, momentum-leak weight).
#[derive(Debug, Clone, Serialize)]
pub struct RigReport {
    pub bones: usize,
    pub secondary: bool,
    pub momentum_leak: bool,
    pub prepare_s: f64,
}

/// Either integrator (or a rig played alone) behind one interface.
pub enum Simulator {
    Full(Box<FullSpaceSim>),
    Reduced(Box<ReducedSim>),
    Mixed(Box<MixedSim>),
    /// CROM's latent dynamics (`[subspace] kind = "crom"`).
    Latent(Box<crate::crom::LatentSim>),
    Rig(Box<RigPlayback>),
}

/// Iterations and convergence of one step, whichever integrator.
#[derive(Debug, Clone, Copy)]
pub struct StepSummary {
    pub iterations: usize,
    pub converged: bool,
}

impl Simulator {
    pub fn step(&mut self, kind: SolveKind) -> Result<StepSummary> {
        match self {
            Simulator::Full(s) => {
                let st = match kind {
                    SolveKind::Dynamic => s.step()?,
                    SolveKind::Static => s.solve_static()?,
                };
                Ok(StepSummary {
                    iterations: st.newton_iters,
                    converged: st.converged,
                })
            }
            Simulator::Reduced(s) => {
                if kind == SolveKind::Static {
                    return Err(Error::Unsupported(
                        "static solves with the reduced integrator".into(),
                    ));
                }
                let st = s.step()?;
                Ok(StepSummary {
                    iterations: st.iterations,
                    converged: st.converged,
                })
            }
            Simulator::Mixed(s) => {
                if kind == SolveKind::Static {
                    return Err(Error::Unsupported(
                        "static solves with the mixed integrator".into(),
                    ));
                }
                let st = s.step()?;
                Ok(StepSummary {
                    iterations: st.iterations,
                    converged: st.converged,
                })
            }
            Simulator::Latent(s) => {
                if kind == SolveKind::Static {
                    return Err(Error::Unsupported(
                        "static solves with CROM's latent integrator".into(),
                    ));
                }
                let st = s.step()?;
                Ok(StepSummary {
                    iterations: st.iterations,
                    converged: st.converged,
                })
            }
            Simulator::Rig(s) => {
                s.step();
                Ok(StepSummary {
                    iterations: 0,
                    converged: true,
                })
            }
        }
    }

    pub fn time(&self) -> f64 {
        match self {
            Simulator::Full(s) => s.time,
            Simulator::Reduced(s) => s.time,
            Simulator::Mixed(s) => s.time,
            Simulator::Latent(s) => s.time(),
            Simulator::Rig(s) => s.time,
        }
    }

    /// Positions, flat 3n (computed from the subspace on request for the reduced integrator).
    pub fn positions(&self) -> Cow<'_, [f64]> {
        match self {
            Simulator::Full(s) => Cow::Borrowed(&s.x),
            Simulator::Reduced(s) => Cow::Owned(s.positions()),
            Simulator::Mixed(s) => Cow::Owned(s.positions()),
            Simulator::Latent(s) => Cow::Owned(s.positions()),
            Simulator::Rig(s) => Cow::Owned(s.positions()),
        }
    }

    pub fn velocities(&self) -> Cow<'_, [f64]> {
        match self {
            Simulator::Full(s) => Cow::Borrowed(&s.v),
            Simulator::Reduced(s) => Cow::Owned(s.velocities()),
            Simulator::Mixed(s) => Cow::Owned(s.velocities()),
            Simulator::Latent(s) => Cow::Owned(s.velocities()),
            Simulator::Rig(s) => Cow::Owned(s.velocities()),
        }
    }

    pub fn displacement(&self) -> Vec<f64> {
        match self {
            Simulator::Full(s) => s.displacement(),
            Simulator::Reduced(s) => s.displacement(),
            Simulator::Mixed(s) => s.displacement(),
            Simulator::Latent(s) => s.displacement(),
            Simulator::Rig(s) => s.displacement_at(s.time),
        }
    }

    /// The integrator's own energy (kinetic + elastic − load work: the full mesh's, or the
    /// reduced model's clustered one); None for a rig played alone.
    pub fn total_energy(&self) -> Result<Option<f64>> {
        match self {
            Simulator::Full(s) => s.total_energy().map(Some),
            Simulator::Reduced(s) => s.total_energy().map(Some),
            Simulator::Mixed(s) => s.total_energy().map(Some),
            Simulator::Latent(s) => s.total_energy().map(Some),
            Simulator::Rig(_) => Ok(None),
        }
    }

    /// The secondary motion (the whole displacement when there is no rig; zero for a rig played
    /// alone).
    pub fn secondary_displacement(&self) -> Vec<f64> {
        match self {
            Simulator::Full(s) => s.secondary_displacement(),
            Simulator::Reduced(s) => s.secondary_displacement(),
            Simulator::Mixed(s) => s.displacement(),
            Simulator::Latent(s) => s.displacement(),
            Simulator::Rig(s) => vec![0.0; s.positions().len()],
        }
    }
}

/// Builds the simulator the scene asks for: the full-space one, or the subspace, clusters and
/// reduced one (nothing of the other is built).
pub fn build_simulator(scene: &Scene, prep: &Body) -> Result<(Simulator, Option<SubspaceReport>)> {
    let spec: &SceneSpec = &scene.spec;
    if spec.rig_only() {
        let rig = prep.rig.as_ref().expect("prepared: the scene has a rig");
        let sim = RigPlayback::new(&prep.mesh, rig.rig.clone(), spec.solve.dt);
        return Ok((Simulator::Rig(Box::new(sim)), None));
    }
    match spec.solve.integrator {
        Integrator::Full => Ok((
            Simulator::Full(Box::new(prep.full_space_sim(spec.sim_config())?)),
            None,
        )),
        Integrator::Reduced
            if spec.subspace.as_ref().map(|s| s.kind) == Some(SubspaceKind::Crom) =>
        {
            let sub = spec.subspace.as_ref().expect("matched");
            let model = crate::crom::load_model(sub.model.as_ref().expect("validated"))?;
            let (sim, build) = crate::crom::scene::latent_sim(
                prep,
                &model,
                sub.clusters,
                sub.seed,
                spec.sim_config(),
            )?;
            let report = SubspaceReport {
                kind: sub.kind,
                dim: build.latent,
                clusters: build.samples,
                from_cache: false,
                subspace_s: 0.0,
                clusters_s: build.cubature_s,
                reduced_matrices_s: build.setup_s,
            };
            Ok((Simulator::Latent(Box::new(sim)), Some(report)))
        }
        Integrator::Reduced => {
            let (sub, built, clusters, clusters_s) = scene_subspace(scene, prep)?;
            let built = match sub.planar {
                Some(axis) => built.planar(axis.index()),
                None => built,
            };
            let t = Instant::now();
            let sim = prep.reduced_sim(built.basis.clone(), &clusters, spec.sim_config())?;
            let report = SubspaceReport {
                kind: sub.kind,
                dim: sim.dim(),
                clusters: sim.num_clusters(),
                from_cache: built.from_cache,
                subspace_s: built.seconds,
                clusters_s,
                reduced_matrices_s: t.elapsed().as_secs_f64(),
            };
            Ok((Simulator::Reduced(Box::new(sim)), Some(report)))
        }
        Integrator::Mfem | Integrator::ReducedFem => {
            let (sub, built, clusters, clusters_s) = scene_subspace(scene, prep)?;
            let built = if sub.drive_response.unwrap_or(true) {
                prep.with_drive_response(built)?
            } else {
                built
            };
            let t = Instant::now();
            let formulation = spec
                .solve
                .integrator
                .mixed_formulation()
                .expect("mfem and reduced-fem have one");
            let mut sim = prep.mixed_sim(
                &built,
                &clusters,
                sub.cubature.unwrap_or_default(),
                formulation,
                spec.sim_config(),
            )?;
            sim.set_hessian(spec.solve.mfem_hessian)?;
            let report = SubspaceReport {
                kind: sub.kind,
                dim: sim.dim(),
                clusters: sim.num_points(),
                from_cache: built.from_cache,
                subspace_s: built.seconds,
                clusters_s,
                reduced_matrices_s: t.elapsed().as_secs_f64(),
            };
            Ok((Simulator::Mixed(Box::new(sim)), Some(report)))
        }
    }
}

/// The scene's `[subspace]`, its basis and clusters (and the clustering's seconds), for the
/// integrators that run in a subspace.
fn scene_subspace<'a>(
    scene: &'a Scene,
    prep: &Body,
) -> Result<(&'a crate::scene::SubspaceSpec, BuiltSubspace, Clusters, f64)> {
    let spec = &scene.spec;
    let sub = spec
        .subspace
        .as_ref()
        .expect("validated: a subspace integrator has a [subspace]");
    let cache = sub.cache.as_ref().map(|c| scene.resolve(c));
    let built = build_subspace(
        prep,
        spec,
        sub.kind,
        sub.modes.count()?,
        cache.as_deref(),
        None,
        sub.snapshot_steps.unwrap_or(spec.solve.steps),
    )?;
    let t = Instant::now();
    let clusters = build_clusters(prep, &built, sub.clusters, sub.seed)?;
    Ok((sub, built, clusters, t.elapsed().as_secs_f64()))
}

/// What an observer sees after each step (and once before the first, at step 0).
pub struct StepView<'a> {
    pub step: usize,
    pub time: f64,
    pub sim: &'a Simulator,
}

/// Runs `scene`; `observe` is called at step 0 and after every step; `progress` gets the step
/// count once and then one tick per step.
pub fn run_scene(
    scene: &Scene,
    mut observe: impl FnMut(StepView),
    progress: &indicatif::ProgressBar,
) -> Result<RunReport> {
    let auto = crate::tune::resolve_auto(scene, |m| progress.set_message(m.to_string()))?;
    let scene = auto.as_ref().map_or(scene, |(s, _)| s);
    let t0 = Instant::now();
    let spec = &scene.spec;
    let prep = prepare(scene)?;
    let (mut sim, subspace) = build_simulator(scene, &prep)?;
    let mut writer = FrameWriter::new(
        &spec.output.dir,
        &spec.output.formats,
        &prep.mesh,
        prep.materials.youngs(),
        prep.labels.clone(),
    )?;
    if let (Some(obj), Some(png)) = (&spec.output.surface, &spec.output.texture) {
        let (obj, png) = (scene.resolve(obj), scene.resolve(png));
        let surface = crate::mesh::io::obj::read_textured(&obj)?;
        let bytes = std::fs::read(&png).map_err(|e| Error::io(&png, e))?;
        writer = writer.with_surface(Surface::embedded(
            &prep.mesh,
            &surface,
            spec.mesh.scale,
            bytes,
            &png,
        )?);
    }
    let precompute = t0.elapsed().as_secs_f64();

    let steps = match spec.solve.kind {
        SolveKind::Dynamic => spec.solve.steps,
        SolveKind::Static => 1,
    };
    progress.set_length(steps as u64);
    writer.write(&prep.mesh, 0.0, &sim.positions(), &sim.velocities())?;
    observe(StepView {
        step: 0,
        time: 0.0,
        sim: &sim,
    });
    let mut step_times = Vec::with_capacity(steps);
    let mut iterations = 0;
    let mut unconverged = 0;
    for step in 1..=steps {
        let ts = Instant::now();
        let stats = sim.step(spec.solve.kind)?;
        step_times.push(ts.elapsed().as_secs_f64());
        iterations += stats.iterations;
        unconverged += usize::from(!stats.converged);
        if step % spec.output.every == 0 || step == steps {
            writer.write(&prep.mesh, sim.time(), &sim.positions(), &sim.velocities())?;
        }
        observe(StepView {
            step,
            time: sim.time(),
            sim: &sim,
        });
        progress.inc(1);
    }
    progress.finish_and_clear();
    let frames_written = writer.frames_written();
    let output_dir = writer.dir().to_path_buf();
    writer.finish()?;
    step_times.sort_by(f64::total_cmp);
    let mut warnings = prep.validation.warnings.clone();
    if unconverged > 0 {
        warnings.push(format!(
            "{unconverged} steps stopped at the iteration cap before converging"
        ));
    }
    if spec.rig_only() && spec.subspace.is_some() {
        warnings.push("[subspace] is ignored: the rig plays without secondary motion".into());
    } else if spec.solve.integrator == Integrator::Full && spec.subspace.is_some() {
        warnings.push("[subspace] is ignored by the full-space integrator".into());
    }
    Ok(RunReport {
        integrator: spec.solve.integrator,
        steps,
        seconds: Seconds {
            precompute,
            total: t0.elapsed().as_secs_f64(),
            per_step_median: step_times.get(step_times.len() / 2).copied().unwrap_or(0.0),
        },
        output_dir,
        frames: frames_written,
        vertices: prep.mesh.num_vertices(),
        tets: prep.mesh.num_tets(),
        iterations,
        unconverged_steps: unconverged,
        subspace,
        auto_subspace: auto.as_ref().map(|a| a.1.clone()),
        rig: prep
            .rig
            .as_ref()
            .zip(spec.rig.as_ref())
            .map(|(r, s)| RigReport {
                bones: r.rig.num_bones(),
                secondary: s.secondary,
                momentum_leak: s.secondary && s.leak,
                prepare_s: r.seconds,
            }),
        warnings,
    })
}
