//! `romflex demo`: the mission in one run. A soft tail (a tapered, curled cylinder romflex
//! generates, `data/demo/tail_whip.toml`) on a two-bone rig whips side to side and stops; the
//! full-space reference, the rig-orthogonal skinning-eigenmode subspace, a POD subspace trained
//! on a *different* motion of the same rig and a LiCROM neural field trained offline on three
//! other motions (`data/demo/tail_field.json`, from `data/demo/train_tail.toml`) simulate its
//! secondary motion. One table compares them (dimension, precompute, time per step, speed-up
//! over full space, trajectory error against full space), and the run leaves pictures: a side-by-side GIF (full space | reduced, coloured by the reduced
//! run's error), a still of the moment of largest motion, the error over time, and a glTF
//! animation of the reduced run.

use crate::bench::{error_over_time, space_time_difference};
use crate::body::{Body, Energy, EnergyMeter};
use crate::error::Result;
use crate::io::gltf;
use crate::io::render::{Canvas, Image, View, colormap, save_gif};
use crate::neural::{FieldWeights, neural_basis};
use crate::output::Surface;
use crate::run::Simulator;
use crate::scene::reduced::full_space_run_of;
use crate::scene::{Scene, SolveKind, prepare};
use crate::subspace::ModeKind;
use faer::Mat;
use serde::Serialize;
use std::path::{Path, PathBuf};

pub mod own_mesh;
use std::time::Instant;

/// Every this many steps a picture is taken.
const PICTURE_EVERY: usize = 4;

/// One simulation of the demo: what it is and how it did.
#[derive(Debug, Clone, Serialize)]
pub struct DemoRun {
    pub kind: String,
    /// Reduced coordinates (0 for full space).
    pub dim: usize,
    pub precompute_s: f64,
    pub ms_per_step: f64,
    /// Full space's median step time over this run's.
    pub speedup: f64,
    /// (Σ_t ‖u_t − u_t^full‖²_M / Σ_t ‖u_t^full‖²_M)^½ of the secondary motion; 0 for full space.
    pub trajectory_error: f64,
    pub unconverged_steps: usize,
    /// Largest and last energy of the run (kinetic + elastic − load work, measured on the
    /// full-space model for every run; the plot is energy_over_time.png).
    pub peak_energy: f64,
    pub final_energy: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct DemoReport {
    pub shape: String,
    pub vertices: usize,
    pub tets: usize,
    pub steps: usize,
    pub dt: f64,
    pub runs: Vec<DemoRun>,
    /// Offline cost of POD's training run (a full-space run of another motion).
    pub pod_training_s: f64,
    /// The neural field the demo loads, and what it was trained on (None: no neural row).
    pub neural_model: Option<String>,
    pub files: Vec<PathBuf>,
}

/// A scene's text and the path it is read as (relative paths in it resolve against that path's
/// folder; errors name it).
#[derive(Debug, Clone)]
pub struct SceneText {
    pub text: String,
    pub path: PathBuf,
}

impl SceneText {
    fn shipped(text: &str, name: &str) -> Self {
        SceneText {
            text: text.to_string(),
            path: Path::new("data/demo").join(name),
        }
    }
}

/// What a demo runs: the scene it scores, the scene of POD's training motion (same mesh and
/// rig), and a trained field for the neural row.
#[derive(Debug, Clone)]
pub struct Case {
    pub shape: String,
    pub scored: SceneText,
    pub pod_training: SceneText,
    pub pod_modes: usize,
    /// The field's JSON and what it is (its file and what it was trained on).
    pub field: Option<(String, String)>,
    pub view: View,
}

/// `romflex demo`: the rigged tail whipping, scored against full space; POD trained on a sway,
/// the neural field on three other motions (data/demo/train_tail.toml).
pub fn tail() -> Case {
    Case {
        shape: "tail (tapered, curled cylinder), two-bone rig".into(),
        scored: SceneText::shipped(
            include_str!("../../data/demo/tail_whip.toml"),
            "tail_whip.toml",
        ),
        pod_training: SceneText::shipped(
            include_str!("../../data/demo/tail_sway.toml"),
            "tail_sway.toml",
        ),
        pod_modes: 16,
        field: Some((
            include_str!("../../data/demo/tail_field.json").into(),
            "data/demo/tail_field.json (k = 16, trained on tail_sway, tail_flick, tail_twist)"
                .into(),
        )),
        view: View {
            up_axis: 2,
            azimuth_deg: -35.0,
            elevation_deg: 50.0,
            width: 360,
            height: 300,
        },
    }
}

/// `romflex demo --rig`: the rigged bar of data/demo_rig.toml, POD trained on a twist of its
/// right end (data/demo/bar_twist.toml).
pub fn bar() -> Case {
    Case {
        shape: "bar, two-bone rig".into(),
        scored: SceneText::shipped(include_str!("../../data/demo_rig.toml"), "../demo_rig.toml"),
        pod_training: SceneText::shipped(
            include_str!("../../data/demo/bar_twist.toml"),
            "bar_twist.toml",
        ),
        pod_modes: 16,
        field: None,
        view: View {
            up_axis: 2,
            azimuth_deg: -30.0,
            elevation_deg: 25.0,
            width: 360,
            height: 240,
        },
    }
}

/// A demo scene, prepared (the rigged tail of `mesh.tail`, see data/demo/).
fn scene_body(scene: &SceneText) -> Result<(Scene, Body)> {
    let scene = Scene::from_str(&scene.text, &scene.path)?;
    let body = prepare(&scene)?;
    Ok((scene, body))
}

/// A run's record: secondary motion (3n × steps), surface positions at the picture steps, step
/// times, convergence.
struct Record {
    secondary: Mat<f64>,
    surface: Surface,
    step_s: Vec<f64>,
    unconverged: usize,
    /// After each step, measured on the full-space model (outside the timed step).
    energy: Vec<Energy>,
}

fn record(
    body: &Body,
    meter: &EnergyMeter,
    mut sim: Simulator,
    steps: usize,
    dt: f64,
) -> Result<Record> {
    let n3 = 3 * body.mesh.num_vertices();
    let mut rec = Record {
        secondary: Mat::zeros(n3, steps),
        surface: Surface::of(&body.mesh),
        step_s: Vec::with_capacity(steps),
        unconverged: 0,
        energy: Vec::with_capacity(steps),
    };
    rec.surface.push(0.0, &sim.positions());
    for s in 0..steps {
        let t = Instant::now();
        rec.unconverged += usize::from(!sim.step(SolveKind::Dynamic)?.converged);
        rec.step_s.push(t.elapsed().as_secs_f64());
        let u = sim.secondary_displacement();
        for i in 0..n3 {
            rec.secondary[(i, s)] = u[i];
        }
        let x = sim.positions();
        rec.energy.push(meter.measure(&x, &sim.velocities())?);
        if (s + 1) % PICTURE_EVERY == 0 {
            rec.surface.push((s + 1) as f64 * dt, &x);
        }
    }
    Ok(rec)
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

/// Runs the tail demo ([`tail`]), writing its pictures to `out`; `progress` hears what runs.
pub fn run(out: &Path, progress: impl FnMut(&str)) -> Result<DemoReport> {
    run_case(&tail(), out, progress)
}

/// Runs a demo case, writing its pictures to `out`.
pub fn run_case(case: &Case, out: &Path, mut progress: impl FnMut(&str)) -> Result<DemoReport> {
    std::fs::create_dir_all(out).map_err(|e| crate::error::Error::io(out, e))?;
    let (whip, body) = scene_body(&case.scored)?;
    let config = whip.spec.sim_config();
    // The whip lasts 1.2 s, the jiggle after it 0.8 s.
    let steps = whip.spec.solve.steps;
    let sub = whip
        .spec
        .subspace
        .as_ref()
        .expect("the whip scene has a subspace");
    let dof_mass = body.dof_mass()?;
    let meter = body.energy_meter(config.gravity)?;
    let dt = config.dt;

    progress("full space");
    let t0 = Instant::now();
    let full = body.full_space_sim(config)?;
    let full_pre = t0.elapsed().as_secs_f64();
    let full_rec = record(&body, &meter, Simulator::Full(Box::new(full)), steps, dt)?;

    progress("skinning eigenmodes");
    let t0 = Instant::now();
    let modes = body.eigenmodes(ModeKind::Skinning, sub.modes.count()?, config.mass, None)?;
    let clusters = body.clusters(&modes, sub.clusters, sub.seed)?;
    let skin = body.reduced_sim(modes.basis.clone(), &clusters, config)?;
    let skin_pre = t0.elapsed().as_secs_f64();
    let skin_dim = skin.dim();
    let skin_rec = record(&body, &meter, Simulator::Reduced(Box::new(skin)), steps, dt)?;

    progress("POD, trained on another motion");
    let t0 = Instant::now();
    let (sway, other) = scene_body(&case.pod_training)?;
    let training = full_space_run_of(&other, config, sway.spec.solve.steps)?;
    let pod_training_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let pod = body.pod_subspace(&training.frames, case.pod_modes, 0, None)?;
    let pod_clusters = body.clusters(&pod, sub.clusters, sub.seed)?;
    let pod_sim = body.reduced_sim(pod.basis.clone(), &pod_clusters, config)?;
    let pod_pre = t0.elapsed().as_secs_f64();
    let pod_dim = pod_sim.dim();
    let pod_rec = record(
        &body,
        &meter,
        Simulator::Reduced(Box::new(pod_sim)),
        steps,
        dt,
    )?;

    let mut neural = None;
    if let Some((json, name)) = &case.field {
        progress("neural field (LiCROM, trained offline on other motions)");
        let t0 = Instant::now();
        let field = FieldWeights::parse(name, json)?;
        let pins = body.pinned.iter().any(|&p| p).then_some(&body.pinned[..]);
        let basis =
            body.rig_orthogonal(neural_basis(&field, &body.mesh.vertices, &dof_mass, pins)?)?;
        let sub_n = body.subspace_from(std::sync::Arc::new(basis));
        let cl = body.clusters(&sub_n, sub.clusters, sub.seed)?;
        let sim = body.reduced_sim(sub_n.basis.clone(), &cl, config)?;
        let pre = t0.elapsed().as_secs_f64();
        let dim = sim.dim();
        neural = Some((
            dim,
            pre,
            record(&body, &meter, Simulator::Reduced(Box::new(sim)), steps, dt)?,
        ));
    }

    let full_ms = 1e3 * median(&full_rec.step_s);
    let row = |kind: &str, dim: usize, pre: f64, rec: &Record| {
        let ms = 1e3 * median(&rec.step_s);
        DemoRun {
            kind: kind.to_string(),
            dim,
            precompute_s: pre,
            ms_per_step: ms,
            speedup: full_ms / ms,
            trajectory_error: space_time_difference(
                &rec.secondary,
                &full_rec.secondary,
                &full_rec.secondary,
                &dof_mass,
            ),
            unconverged_steps: rec.unconverged,
            peak_energy: rec
                .energy
                .iter()
                .map(Energy::total)
                .fold(f64::NEG_INFINITY, f64::max),
            final_energy: rec.energy.last().map_or(0.0, Energy::total),
        }
    };
    let mut runs = vec![
        row("full space", 0, full_pre, &full_rec),
        row("skinning eigenmodes", skin_dim, skin_pre, &skin_rec),
        row("POD (other motion)", pod_dim, pod_pre, &pod_rec),
    ];
    let mut pictured = vec![("skinning", &skin_rec), ("POD", &pod_rec)];
    if let Some((dim, pre, rec)) = &neural {
        runs.push(row("neural (LiCROM)", *dim, *pre, rec));
        pictured.push(("neural", rec));
    }

    progress("pictures");
    let files = pictures(out, &body, &full_rec, &pictured, case.view, dt)?;
    Ok(DemoReport {
        shape: case.shape.clone(),
        neural_model: case.field.as_ref().map(|f| f.1.clone()),
        vertices: body.mesh.num_vertices(),
        tets: body.mesh.num_tets(),
        steps,
        dt: config.dt,
        runs,
        pod_training_s,
        files,
    })
}

/// Per picture frame, each surface vertex's error |u − u_full| over the largest full-space
/// secondary motion of the run (so colours compare across frames).
fn error_colors(body: &Body, full: &Record, run: &Record) -> Vec<Vec<[f64; 3]>> {
    let n3 = 3 * body.mesh.num_vertices();
    let mut peak = 0.0f64;
    for s in 0..full.secondary.ncols() {
        for v in 0..n3 / 3 {
            let m: f64 = (0..3).map(|d| full.secondary[(3 * v + d, s)].powi(2)).sum();
            peak = peak.max(m.sqrt());
        }
    }
    let mut colors = vec![run.surface.vertices.iter().map(|_| colormap(0.0)).collect()];
    for k in 1..run.surface.frames.len() {
        let s = k * PICTURE_EVERY - 1;
        colors.push(
            run.surface
                .vertices
                .iter()
                .map(|&v| {
                    let e: f64 = (0..3)
                        .map(|d| {
                            (run.secondary[(3 * v + d, s)] - full.secondary[(3 * v + d, s)]).powi(2)
                        })
                        .sum();
                    colormap(if peak > 0.0 { e.sqrt() / peak } else { 0.0 })
                })
                .collect(),
        );
    }
    colors
}

fn pictures(
    out: &Path,
    body: &Body,
    full: &Record,
    runs: &[(&str, &Record)],
    view: View,
    dt: f64,
) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    // One camera for every picture, fitted to the whole motion of every run.
    let all: Vec<[f64; 3]> = std::iter::once(full)
        .chain(runs.iter().map(|r| r.1))
        .flat_map(|r| r.surface.frames.iter().flatten().copied())
        .collect();
    let camera = view.camera(&all, 0.05)?;
    let (skin_name, skin) = runs[0];
    let colors = error_colors(body, full, skin);
    let faces = &full.surface.faces;
    let frames: Vec<Image> = (0..full.surface.frames.len())
        .map(|k| {
            let mut left = Canvas::new(&camera, [255, 255, 255]);
            left.draw(&camera, &full.surface.frames[k], faces, None);
            let mut right = Canvas::new(&camera, [255, 255, 255]);
            right.draw(&camera, &skin.surface.frames[k], faces, Some(&colors[k]));
            Image::beside(&[left.image, right.image])
        })
        .collect::<Result<_>>()?;
    let gif = out.join("demo.gif");
    save_gif(&gif, &frames, 40)?;
    files.push(gif);
    // The still: the frame where the full-space secondary motion is largest.
    let size = |k: usize| -> f64 {
        if k == 0 {
            return 0.0;
        }
        full.secondary
            .col(k * PICTURE_EVERY - 1)
            .iter()
            .map(|v| v * v)
            .sum()
    };
    let best = (0..frames.len())
        .max_by(|&a, &b| size(a).total_cmp(&size(b)))
        .unwrap_or(0);
    let still = out.join("demo.png");
    frames[best].save_png(&still)?;
    files.push(still);
    // Error over time, per reduced run.
    let dof_mass = body.dof_mass()?;
    let curves: Vec<(String, Vec<(f64, f64)>)> = runs
        .iter()
        .map(|(name, r)| {
            let e = error_over_time(&r.secondary, &full.secondary, &dof_mass);
            let pts = e.iter().enumerate().map(|(s, &e)| ((s + 1) as f64 * dt, e));
            (name.to_string(), pts.collect())
        })
        .collect();
    let plot = out.join("error_over_time.png");
    crate::plot::line_plot_curves(
        &plot,
        "romflex demo: secondary-motion error against full space",
        "time (s)",
        "error / RMS of the full-space motion",
        &curves,
    )?;
    files.push(plot);
    // Energy over time, every run measured on the same full-space model.
    let curves: Vec<(String, Vec<(f64, f64)>)> = std::iter::once(("full space", full))
        .chain(runs.iter().copied())
        .map(|(name, r)| {
            let pts = r.energy.iter().enumerate();
            let pts = pts.map(|(s, e)| ((s + 1) as f64 * dt, e.total())).collect();
            (name.to_string(), pts)
        })
        .collect();
    let plot = out.join("energy_over_time.png");
    crate::plot::line_plot_curves(
        &plot,
        "romflex demo: energy (kinetic + elastic - load work), on the full-space model",
        "time (s)",
        "energy (J)",
        &curves,
    )?;
    files.push(plot);
    let glb = out.join(format!("{}.glb", skin_name));
    gltf::write_glb(
        &glb,
        &gltf::SurfaceAnimation {
            faces,
            frames: &skin.surface.frames,
            times: &skin.surface.times,
            color: [0.85, 0.55, 0.35, 1.0],
            texture: None,
        },
    )?;
    files.push(glb);
    Ok(files)
}
