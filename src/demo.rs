//! `romflex demo`: the mission in one run. A soft tail (a tapered, curled cylinder this module
//! generates) on a two-bone rig whips side to side and stops; the full-space reference, the
//! rig-orthogonal skinning-eigenmode subspace and a POD subspace trained on a *different* motion
//! of the same rig simulate its secondary motion. One table compares them (dimension,
//! precompute, time per step, speed-up over full space, trajectory error against full space),
//! and the run leaves pictures: a side-by-side GIF (full space | reduced, coloured by the reduced
//! run's error), a still of the moment of largest motion, the error over time, and a glTF
//! animation of the reduced run.

use crate::bench::space_time_difference;
use crate::body::{Body, Leak};
use crate::error::Result;
use crate::fem::{EnergyModel, Material};
use crate::io::gltf;
use crate::io::render::{Camera, Canvas, Image, View, colormap, save_gif};
use crate::mesh::generate::tail_mesh;
use crate::output::Surface;
use crate::rig::animation::pivot_rotation;
use crate::rig::{Animation, Track};
use crate::sim::{MassKind, SimConfig};
use crate::subspace::ModeKind;
use faer::Mat;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Steps of the demo run (h = 0.01 s): the whip lasts 1.2 s, the jiggle after it 0.8 s.
pub const STEPS: usize = 200;
/// Steps of the other motion POD is trained on.
const TRAINING_STEPS: usize = 120;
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
    pub files: Vec<PathBuf>,
}

/// The tail: 1 m long, radius 0.12 m tapering to 0.04 m, curled up by 0.5 rad; ARAP with
/// E = 2e4 Pa (μ = 7.7 kPa at ν = 0.3), ρ = 1000 kg/m³.
pub fn tail() -> Result<crate::mesh::TetMesh> {
    tail_mesh(1.0, 0.12, 0.04, 0.5, [24, 3])
}

/// Bone 0 holds the base (x < 0.08 m); bone 1, the tail's last quarter, follows `keys`
/// (time, rotation vector about the base's centre).
fn rigged_tail(mesh: crate::mesh::TetMesh, keys: &[(f64, [f64; 3])]) -> Result<Body> {
    let mut builder = Body::builder(mesh.vertices, mesh.tets)?
        .material(Material {
            youngs: 2e4,
            poisson: 0.3,
            density: 1e3,
        })?
        .energy(EnergyModel::Arap);
    let (m, diffusion) = builder.mesh_and_diffusion()?;
    let n = m.num_vertices();
    let x_max = m
        .vertices
        .iter()
        .map(|p| p[0])
        .fold(f64::NEG_INFINITY, f64::max);
    let mut fixed = vec![false; n];
    let mut values = Mat::<f64>::zeros(n, 2);
    for (v, p) in m.vertices.iter().enumerate() {
        if p[0] < 0.08 {
            fixed[v] = true;
            values[(v, 0)] = 1.0;
        } else if p[0] > 0.75 * x_max {
            fixed[v] = true;
            values[(v, 1)] = 1.0;
        }
    }
    let weights = diffusion.diffuse(&fixed, &values, None)?;
    let pivot = [0.0; 3];
    let tracks = vec![
        Track {
            times: vec![0.0],
            poses: vec![crate::rig::IDENTITY],
            pivot,
        },
        Track {
            times: keys.iter().map(|k| k.0).collect(),
            poses: keys
                .iter()
                .map(|k| pivot_rotation(k.1, [0.0; 3], pivot))
                .collect(),
            pivot,
        },
    ];
    let leak = Leak::DiffusionTime((0.05 * m.diameter()).powi(2));
    builder
        .rig(weights, Some(Animation::new(tracks, false)?), leak)?
        .build()
}

/// The demo's motion: side to side about the vertical, three swings, then still.
fn whip() -> Vec<(f64, [f64; 3])> {
    vec![
        (0.0, [0.0; 3]),
        (0.3, [0.0, 0.0, 0.7]),
        (0.6, [0.0, 0.0, -0.7]),
        (0.9, [0.0, 0.0, 0.7]),
        (1.2, [0.0, 0.0, 0.0]),
    ]
}

/// POD's training motion: up and down, then a slow twist to the side.
fn training_motion() -> Vec<(f64, [f64; 3])> {
    vec![
        (0.0, [0.0; 3]),
        (0.25, [0.0, -0.6, 0.0]),
        (0.5, [0.0, 0.5, 0.0]),
        (0.8, [0.0, 0.0, 0.5]),
        (1.2, [0.0, 0.0, 0.0]),
    ]
}

/// A run's record: secondary motion (3n × steps), surface positions at the picture steps, step
/// times, convergence.
struct Record {
    secondary: Mat<f64>,
    surface: Surface,
    step_s: Vec<f64>,
    unconverged: usize,
}

/// What the demo reads of either integrator.
trait Stepper {
    fn advance(&mut self) -> Result<bool>;
    fn x(&self) -> Vec<f64>;
    fn secondary(&self) -> Vec<f64>;
}

impl Stepper for crate::sim::FullSpaceSim {
    fn advance(&mut self) -> Result<bool> {
        Ok(self.step()?.converged)
    }
    fn x(&self) -> Vec<f64> {
        self.x.clone()
    }
    fn secondary(&self) -> Vec<f64> {
        self.secondary_displacement()
    }
}

impl Stepper for crate::sim::ReducedSim {
    fn advance(&mut self) -> Result<bool> {
        Ok(self.step()?.converged)
    }
    fn x(&self) -> Vec<f64> {
        self.positions()
    }
    fn secondary(&self) -> Vec<f64> {
        self.secondary_displacement()
    }
}

fn record(body: &Body, sim: &mut dyn Stepper) -> Result<Record> {
    let n3 = 3 * body.mesh.num_vertices();
    let mut rec = Record {
        secondary: Mat::zeros(n3, STEPS),
        surface: Surface::of(&body.mesh),
        step_s: Vec::with_capacity(STEPS),
        unconverged: 0,
    };
    rec.surface.push(0.0, &sim.x());
    for s in 0..STEPS {
        let t = Instant::now();
        rec.unconverged += usize::from(!sim.advance()?);
        rec.step_s.push(t.elapsed().as_secs_f64());
        let u = sim.secondary();
        for i in 0..n3 {
            rec.secondary[(i, s)] = u[i];
        }
        if (s + 1) % PICTURE_EVERY == 0 {
            rec.surface.push((s + 1) as f64 * 0.01, &sim.x());
        }
    }
    Ok(rec)
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

/// Runs the demo, writing its pictures to `out`; `progress` hears what runs.
pub fn run(out: &Path, mut progress: impl FnMut(&str)) -> Result<DemoReport> {
    std::fs::create_dir_all(out).map_err(|e| crate::error::Error::io(out, e))?;
    let config = SimConfig {
        dt: 0.01,
        gravity: [0.0; 3],
        mass: MassKind::Lumped,
        newton_tol: 1e-8,
        max_newton_iters: 30,
        ..Default::default()
    };
    let mesh = tail()?;
    let body = rigged_tail(mesh.clone(), &whip())?;
    let dof_mass = body.dof_mass()?;

    progress("full space");
    let t0 = Instant::now();
    let mut full = body.full_space_sim(config)?;
    let full_pre = t0.elapsed().as_secs_f64();
    let full_rec = record(&body, &mut full)?;

    progress("skinning eigenmodes");
    let t0 = Instant::now();
    let modes = body.eigenmodes(ModeKind::Skinning, 12, config.mass, None)?;
    let clusters = body.clusters(&modes, 60, 0)?;
    let mut skin = body.reduced_sim(modes.basis.clone(), &clusters, config)?;
    let skin_pre = t0.elapsed().as_secs_f64();
    let skin_dim = skin.dim();
    let skin_rec = record(&body, &mut skin)?;

    progress("POD, trained on another motion");
    let t0 = Instant::now();
    let other = rigged_tail(mesh, &training_motion())?;
    let training = crate::scene::reduced::full_space_run_of(&other, config, TRAINING_STEPS)?;
    let pod_training_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let pod = body.pod_subspace(&training.frames, 16)?;
    let pod_clusters = body.clusters(&pod, 60, 0)?;
    let mut pod_sim = body.reduced_sim(pod.basis.clone(), &pod_clusters, config)?;
    let pod_pre = t0.elapsed().as_secs_f64();
    let pod_dim = pod_sim.dim();
    let pod_rec = record(&body, &mut pod_sim)?;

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
        }
    };
    let runs = vec![
        row("full space", 0, full_pre, &full_rec),
        row("skinning eigenmodes", skin_dim, skin_pre, &skin_rec),
        row("POD (other motion)", pod_dim, pod_pre, &pod_rec),
    ];

    progress("pictures");
    let files = pictures(
        out,
        &body,
        &full_rec,
        &[("skinning", &skin_rec), ("POD", &pod_rec)],
    )?;
    Ok(DemoReport {
        shape: "tail (tapered, curled cylinder), two-bone rig".into(),
        vertices: body.mesh.num_vertices(),
        tets: body.mesh.num_tets(),
        steps: STEPS,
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
) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let view = View {
        up_axis: 2,
        azimuth_deg: -35.0,
        elevation_deg: 50.0,
        width: 360,
        height: 300,
    };
    // One camera for every picture, fitted to the whole motion of every run.
    let all: Vec<[f64; 3]> = std::iter::once(full)
        .chain(runs.iter().map(|r| r.1))
        .flat_map(|r| r.surface.frames.iter().flatten().copied())
        .collect();
    let camera = Camera::fit(
        &all,
        view.up_axis,
        view.azimuth_deg,
        view.elevation_deg,
        view.width,
        view.height,
        0.05,
    )?;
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
    let norm = |m: &Mat<f64>, s: usize| -> f64 {
        (0..m.nrows())
            .map(|i| dof_mass[i] * m[(i, s)].powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let rms = ((0..full.secondary.ncols())
        .map(|s| norm(&full.secondary, s).powi(2))
        .sum::<f64>()
        / full.secondary.ncols() as f64)
        .sqrt();
    let curves: Vec<(String, Vec<(f64, f64)>)> = runs
        .iter()
        .map(|(name, r)| {
            let diff = &r.secondary - &full.secondary;
            (
                name.to_string(),
                (0..diff.ncols())
                    .map(|s| ((s + 1) as f64 * 0.01, norm(&diff, s) / rms))
                    .collect(),
            )
        })
        .collect();
    let series: Vec<crate::plot::Series> = curves
        .iter()
        .map(|(name, pts)| crate::plot::Series { name, points: pts })
        .collect();
    let plot = out.join("error_over_time.png");
    crate::plot::line_plot(
        &plot,
        "romflex demo: secondary-motion error against full space",
        "time (s)",
        "error / RMS of the full-space motion",
        &series,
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
        },
    )?;
    files.push(glb);
    Ok(files)
}
