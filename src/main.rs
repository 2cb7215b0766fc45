//! The `romflex` command-line tool. Every failure prints one `error: …` line and exits 1.

use clap::{Parser, Subcommand};
use romflex::error::{Error, Result};
use romflex::mesh::io::{gmsh, load_mesh, medit, obj, vtu, write_file};
use romflex::mesh::{ValidationOptions, boundary_faces, connected_components};
use romflex::run::run_scene;
use romflex::scene::Scene;
use serde_json::json;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(
    name = "romflex",
    version,
    about = "Fast, accurate reduced-order elastodynamics on tet meshes"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print counts, volume, boundary and connectivity of a tet mesh.
    Inspect {
        mesh: PathBuf,
        /// One JSON object on stdout.
        #[arg(long)]
        json: bool,
        /// Flip inverted tets (with a warning) instead of rejecting the mesh.
        #[arg(long)]
        reorient: bool,
    },
    /// Run a scene (TOML) and write its frames.
    Simulate {
        scene: PathBuf,
        #[arg(long)]
        json: bool,
        /// Override the scene's output directory.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The mission in one run: a rigged soft tail simulated in full space, in skinning
    /// eigenmodes and in POD trained on another motion; one table, pictures (GIF, PNG, error
    /// plot) and a glTF of the reduced run in ./romflex-demo/. --rig: the rigged bar and its
    /// jiggle plot; --beam: the full-space cantilever and its tip plot.
    Demo {
        #[arg(long, default_value = "romflex-demo")]
        out: PathBuf,
        #[arg(long)]
        json: bool,
        #[arg(long, conflicts_with = "beam")]
        rig: bool,
        #[arg(long)]
        beam: bool,
        /// Run the comparison on this tet mesh instead of the tail (scaled to unit length and
        /// given the tail's two-bone rig; the neural row needs `--features train`).
        #[arg(long, conflicts_with_all = ["beam", "rig"])]
        mesh: Option<PathBuf>,
    },
    /// Compute the smallest eigenmodes (displacement or skinning) of a mesh.
    Modes {
        mesh: PathBuf,
        #[arg(long, value_enum, default_value = "skinning")]
        kind: ModeKindArg,
        #[arg(short = 'm', long = "modes", default_value_t = 16)]
        count: usize,
        #[arg(long, default_value_t = 1e5)]
        youngs: f64,
        #[arg(long, default_value_t = 0.4)]
        poisson: f64,
        #[arg(long, default_value_t = 1000.0)]
        density: f64,
        #[arg(long)]
        json: bool,
        #[arg(long)]
        reorient: bool,
        /// Cache directory: a basis computed before for the same inputs is read, not recomputed.
        #[arg(long)]
        cache: Option<PathBuf>,
        /// How cache entries are stored (h5 needs the `hdf5` feature).
        #[arg(long, value_enum, default_value = "native")]
        cache_format: CacheFormatArg,
        /// Write the basis: `.h5` (HDF5, feature `hdf5`) or the native format (any other name).
        #[arg(long)]
        out: Option<PathBuf>,
        /// B = the consistent mass matrix instead of the lumped (diagonal) one.
        #[arg(long)]
        consistent_mass: bool,
    },
    /// Reduced integrator against the full-space reference over a sweep of modes × clusters:
    /// a table (or JSON) of precompute, ms per step and max relative error, and a PNG.
    Bench {
        scene: PathBuf,
        /// Comma-separated mode counts.
        #[arg(long, value_delimiter = ',', default_value = "4,8,16,32")]
        modes: Vec<usize>,
        /// Comma-separated cluster counts.
        #[arg(long, value_delimiter = ',', default_value = "25,50,100,200")]
        clusters: Vec<usize>,
        /// Compare subspace kinds (e.g. neural,pod,skinning): `--modes` are then dimensions.
        #[arg(long, value_delimiter = ',', value_enum)]
        kinds: Vec<KindArg>,
        /// Where to write the error-against-time plot.
        #[arg(long, default_value = "bench_pareto.png")]
        plot: PathBuf,
        /// Store the full-space reference run here (a native snapshot file and FILE.json) and
        /// reuse it while the scene is unchanged.
        #[arg(long)]
        reference: Option<PathBuf>,
        /// Skip the error budget (Galerkin, cubature and convergence errors: one exact-
        /// integration run per mode count and one tightly solved run per cluster count).
        #[arg(long)]
        no_budget: bool,
        /// The CROM model for `--kinds crom,…` (default: the scene's model when its kind is
        /// crom).
        #[arg(long)]
        crom_model: Option<PathBuf>,
        /// Run each cluster count with these cluster rotation models (constant, linear;
        /// default: the scene's `solve.cluster_rotations`), side by side in one process.
        #[arg(long, value_delimiter = ',', value_enum)]
        cluster_rotations: Vec<RotationsArg>,
        /// POD: add this many displacement eigenmodes (rig-orthogonal with a rig) to the POD
        /// vectors, instead of the scene's `subspace.vibration_modes`.
        #[arg(long)]
        vibration_modes: Option<usize>,
        #[arg(long)]
        json: bool,
    },
    /// Choose the subspace for an error target: the cheapest mode and cluster counts whose
    /// trajectory error against the scene's full-space reference is at most the target
    /// (coarse to fine, one eigensolve), printed as a `[subspace]` snippet.
    Tune {
        scene: PathBuf,
        #[arg(long)]
        target_error: f64,
        /// Also require the median step to take at most this many milliseconds.
        #[arg(long)]
        budget_ms: Option<f64>,
        /// Store / reuse the full-space reference run here (as `bench --reference`).
        #[arg(long)]
        reference: Option<PathBuf>,
        /// Also run every grid setting and report how close the search came to the best.
        #[arg(long)]
        exhaustive: bool,
        /// Write the chosen `[subspace]` snippet to this file.
        #[arg(long)]
        write: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// A heterogeneous pendulum's physics per integrator (default: mfem against reduced-fem):
    /// swing amplitude per half-swing, peak angular momentum about the pin, energy change, the
    /// stiff part's rotation, time per step; with `full` in the list, errors against it.
    Swing {
        scene: PathBuf,
        #[arg(long, value_delimiter = ',', default_value = "mfem,reduced-fem")]
        integrators: Vec<String>,
        /// Steps per run (default: the scene's).
        #[arg(long)]
        steps: Option<usize>,
        /// Run each reduced integrator with each of these mode counts (default: the scene's).
        #[arg(long, value_delimiter = ',')]
        modes: Vec<usize>,
        /// ... and each of these cluster counts (default: the scene's).
        #[arg(long, value_delimiter = ',')]
        clusters: Vec<usize>,
        #[arg(long)]
        json: bool,
    },
    /// Optimize an actuated scene's gait (its [actuation], [contact] and [gait]): CMA-ES over the
    /// modes' sinusoids (amplitude, period, phase), rollouts of a generation in parallel; writes
    /// the best gait (gait.json, after every generation), its frames, com_path.png,
    /// objective.png and optimize.json to the scene's output dir.
    Optimize {
        scene: PathBuf,
        #[arg(long, default_value_t = 30)]
        generations: usize,
        #[arg(long, default_value_t = 16)]
        population: usize,
        /// Every seed, 0 included, is a seed: the same seed repeats the run.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// CMA-ES's initial step in the unit search box.
        #[arg(long, default_value_t = 0.25)]
        sigma: f64,
        #[arg(long)]
        json: bool,
    },
    /// Train a neural (LiCROM) subspace from a config TOML: snapshots from training scenes or
    /// a dataset, then the field, its loss curve and a report. Needs the `train` feature.
    Train {
        config: PathBuf,
        #[arg(long)]
        json: bool,
        /// Continue from the checkpoint in `output.checkpoints`.
        #[arg(long)]
        resume: bool,
    },
    /// Convert a mesh to .mesh (MEDIT), .msh (Gmsh 2.2), .node/.ele (TetGen), .vtu, or .obj (boundary).
    Convert {
        input: PathBuf,
        output: PathBuf,
        #[arg(long)]
        reorient: bool,
    },
    /// Run a scene and write pictures of its motion (the scene's `[output]` dir and frame
    /// interval): an animated GIF, PNG frames and/or a glTF animation.
    Render {
        scene: PathBuf,
        /// Comma-separated: gif, png, gltf.
        #[arg(long, value_delimiter = ',', default_value = "gif,gltf")]
        formats: Vec<String>,
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum KindArg {
    Skinning,
    Displacement,
    Pod,
    Neural,
    #[value(name = "shape_space")]
    ShapeSpace,
    Crom,
}

impl From<KindArg> for romflex::scene::SubspaceKind {
    fn from(k: KindArg) -> Self {
        use romflex::scene::SubspaceKind as S;
        match k {
            KindArg::Skinning => S::Skinning,
            KindArg::Displacement => S::Displacement,
            KindArg::Pod => S::Pod,
            KindArg::Neural => S::Neural,
            KindArg::ShapeSpace => S::ShapeSpace,
            KindArg::Crom => S::Crom,
        }
    }
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum RotationsArg {
    Constant,
    Linear,
}

impl From<RotationsArg> for romflex::sim::ClusterRotations {
    fn from(r: RotationsArg) -> Self {
        match r {
            RotationsArg::Constant => Self::Constant,
            RotationsArg::Linear => Self::Linear,
        }
    }
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ModeKindArg {
    Skinning,
    Displacement,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum CacheFormatArg {
    Native,
    H5,
}

impl From<CacheFormatArg> for romflex::subspace::cache::CacheFormat {
    fn from(f: CacheFormatArg) -> Self {
        match f {
            CacheFormatArg::Native => Self::Native,
            CacheFormatArg::H5 => Self::H5,
        }
    }
}

#[allow(clippy::too_many_arguments)] // one per CLI flag
fn modes(
    path: &Path,
    kind: ModeKindArg,
    count: usize,
    material: romflex::fem::Material,
    json: bool,
    reorient: bool,
    cache: Option<&Path>,
    cache_format: CacheFormatArg,
    out: Option<&Path>,
    consistent_mass: bool,
) -> Result<()> {
    use romflex::subspace::{ModeKind, ModeOptions, compute_modes};
    let material = material.validated("")?;
    let t0 = std::time::Instant::now();
    let (loaded, report) = load_mesh(path, ValidationOptions { reorient })?;
    warn(json, &report.warnings);
    let mesh = &loaded.mesh;
    let kind = match kind {
        ModeKindArg::Skinning => ModeKind::Skinning,
        ModeKindArg::Displacement => ModeKind::Displacement,
    };
    let spinner = progress_bar(json);
    spinner.set_message("eigensolve");
    let mats = romflex::fem::MaterialField::uniform(material, mesh.num_tets());
    let opts = ModeOptions {
        kind,
        mass: if consistent_mass {
            romflex::sim::MassKind::Consistent
        } else {
            romflex::sim::MassKind::Lumped
        },
        count,
        pinned: None,
        rig: None,
    };
    let (m, cached) = match cache {
        Some(dir) => romflex::subspace::cache::compute_modes_cached(
            mesh,
            &mats,
            &opts,
            dir,
            cache_format.into(),
        )?,
        None => (compute_modes(mesh, &mats, &opts)?, false),
    };
    spinner.finish_and_clear();
    if let Some(file) = out {
        romflex::subspace::cache::save_modes(file, &m)?;
    }
    let p = &m.pairs;
    let report = json!({
        "mesh": path,
        "vertices": mesh.num_vertices(),
        "tets": mesh.num_tets(),
        "kind": kind,
        "eigenvalues": p.values,
        "residuals": p.residuals,
        "shift": p.shift,
        "factor_values": p.factor_len,
        "cached": cached,
        "seconds": {
            "assembly": m.assembly_s,
            "factorization": p.factorization_s,
            "eigensolve": p.eigensolve_s,
            "total": t0.elapsed().as_secs_f64(),
        },
        "out": out,
    });
    if json {
        println!("{report}");
    } else {
        println!(
            "{} {kind:?} modes of {} ({} vertices, {} tets)",
            count,
            path.display(),
            mesh.num_vertices(),
            mesh.num_tets()
        );
        for (j, (v, r)) in p.values.iter().zip(&p.residuals).enumerate() {
            println!("  {j:3}  λ = {v:<24e} residual {r:.1e}");
        }
        println!("  seconds: {}", report["seconds"]);
    }
    Ok(())
}

fn bench(
    path: &Path,
    kinds: &[KindArg],
    modes: &[usize],
    clusters: &[usize],
    plot: &Path,
    options: romflex::bench::SweepOptions<'_>,
    json: bool,
) -> Result<()> {
    let scene = Scene::load(path)?;
    let spinner = progress_bar(json);
    let kinds: Vec<_> = kinds.iter().map(|&k| k.into()).collect();
    let report = romflex::bench::sweep(&scene, &kinds, modes, clusters, &options, |m| {
        spinner.set_message(m.to_string());
        spinner.tick();
    })?;
    spinner.finish_and_clear();
    romflex::bench::pareto_plot(&report, plot)?;
    let stem = plot
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("pareto");
    let error_plot = plot.with_file_name(format!("{stem}_error_over_time.png"));
    romflex::bench::error_over_time_plot(&report, &error_plot)?;
    if json {
        let mut v = serde_json::to_value(&report).expect("report serializes");
        v["plot"] = json!(plot);
        v["error_plot"] = json!(error_plot);
        println!("{v}");
    } else {
        println!(
            "{:?} subspace, {} vertices / {} tets, {} steps; full space: {:.3} ms per step, \
             {} of its steps unconverged",
            report.kinds,
            report.vertices,
            report.tets,
            report.steps,
            report.full_ms_per_step,
            report.reference_unconverged_steps
        );
        if report.rigged {
            println!("rigged scene: errors are those of the secondary motion");
        }
        println!(
            "{:>9} {:>6} {:>8} {:>8} {:>5} {:>10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>6} {:>5}",
            "kind",
            "modes",
            "clusters",
            "rotation",
            "dim",
            "precomp s",
            "ms/step",
            "max err",
            "traj err",
            "floor",
            "galerkin",
            "cubature",
            "converge",
            "iters",
            "unconv"
        );
        let budget = |v: Option<f64>| v.map_or("-".to_string(), |e| format!("{e:.3e}"));
        for r in &report.runs {
            println!(
                "{:>9} {:>6} {:>8} {:>8} {:>5} {:>10.3} {:>9.4} {:>9.3e} {:>9.3e} {:>9.3e} {:>9} {:>9} {:>9} {:>6.1} {:>5}",
                format!("{:?}", r.kind),
                match r.vibration_modes {
                    0 => r.modes.to_string(),
                    v => format!("{}+{v}", r.modes),
                },
                r.clusters_used,
                format!("{:?}", r.cluster_rotations).to_lowercase(),
                r.dim,
                r.precompute_s,
                r.ms_per_step,
                r.max_rel_error,
                r.trajectory_rel_error,
                r.projection_rel_error,
                budget(r.budget.as_ref().map(|b| b.galerkin_rel_error)),
                budget(r.budget.as_ref().map(|b| b.cubature_rel_error)),
                budget(r.budget.as_ref().map(|b| b.convergence_rel_error)),
                r.mean_iterations,
                r.unconverged_steps
            );
        }
        println!("plot: {}", plot.display());
    }
    Ok(())
}

#[cfg(feature = "train")]
fn train(config: &Path, json: bool, resume: bool) -> Result<()> {
    match romflex::shape_space::train::network_kind(config)?.as_str() {
        "shape_space" => return train_shape_space(config, json, resume),
        "crom" => return train_crom(config, json, resume),
        _ => {}
    }
    let job = romflex::neural::train::TrainJob::load(config)?;
    let bar = progress_bar(json);
    bar.set_length(job.config.schedule.epochs as u64);
    let report = job.run(
        resume,
        |m| {
            bar.set_message(m.to_string());
            bar.tick();
        },
        |p| {
            bar.set_position(p.epoch as u64 + 1);
            bar.set_message(format!("loss {:.3e}", p.last.loss));
        },
    )?;
    bar.finish_and_clear();
    if json {
        print_json(&report);
    } else {
        println!(
            "{} sequences, {} frames over {} points; snapshots {:.1} s",
            report.sequences, report.frames, report.points, report.snapshot_s
        );
        println!(
            "{} epochs in {:.1} s ({:.3e} point-frames/s): loss {:.3e} -> {:.3e}",
            report.epochs_run,
            report.training_s,
            report.samples_per_second,
            report.first_loss,
            report.final_loss
        );
        println!("model: {}", report.model.display());
        if let Some(p) = &report.loss_plot {
            println!("loss curve: {}", p.display());
        }
    }
    Ok(())
}

#[cfg(feature = "train")]
fn train_crom(config: &Path, json: bool, resume: bool) -> Result<()> {
    let job = romflex::crom::train::CromTrainJob::load(config)?;
    let bar = progress_bar(json);
    bar.set_length(job.config.schedule.epochs as u64);
    let report = job.run(
        resume,
        |m| {
            bar.set_message(m.to_string());
            bar.tick();
        },
        |e| {
            bar.set_position(e.epoch as u64 + 1);
            bar.set_message(format!("loss {:.3e}", e.loss));
        },
    )?;
    bar.finish_and_clear();
    if json {
        print_json(&report);
    } else {
        println!(
            "CROM, r = {}: {} sequences, {} frames over {} points; snapshots {:.1} s",
            report.latent, report.sequences, report.frames, report.points, report.snapshot_s
        );
        println!(
            "{} epochs in {:.1} s ({:.3e} decoder point evaluations/s): loss {:.3e} -> {:.3e}",
            report.epochs_run,
            report.training_s,
            report.samples_per_second,
            report.first_loss,
            report.final_loss
        );
        println!("model: {}", report.model.display());
        if let Some(p) = &report.loss_plot {
            println!("loss curve: {}", p.display());
        }
    }
    Ok(())
}

#[cfg(feature = "train")]
fn train_shape_space(config: &Path, json: bool, resume: bool) -> Result<()> {
    let job = romflex::shape_space::train::ShapeTrainJob::load(config)?;
    let bar = progress_bar(json);
    bar.set_length(job.config.schedule.steps as u64);
    let report = job.run(resume, |r, _| {
        bar.set_position(r.step as u64 + 1);
        bar.set_message(format!("loss {:.4}", r.loss));
    })?;
    bar.finish_and_clear();
    if json {
        print_json(&report);
    } else {
        println!(
            "shape family over β = ({}): {} steps in {:.1} s ({:.3e} point evaluations/s)",
            report.parameters.join(", "),
            report.steps_run,
            report.training_s,
            report.samples_per_second
        );
        println!(
            "loss (Σ log Rayleigh quotient) {:.4} -> {:.4}",
            report.first_loss, report.final_loss
        );
        let rq: Vec<String> = report
            .final_rayleigh
            .iter()
            .map(|v| format!("{v:.3}"))
            .collect();
        println!("last batch's Rayleigh quotients: {}", rq.join(" "));
        println!("model: {}", report.model.display());
        if let Some(p) = &report.loss_plot {
            println!("loss curve: {}", p.display());
        }
    }
    Ok(())
}

#[cfg(not(feature = "train"))]
fn train(_config: &Path, _json: bool, _resume: bool) -> Result<()> {
    Err(Error::Unsupported(
        "training needs burn: rebuild with `cargo build --release --features train`".into(),
    ))
}

fn progress_bar(json: bool) -> indicatif::ProgressBar {
    if json || !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(0);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} steps  {elapsed} (eta {eta})")
    {
        bar.set_style(style);
    }
    bar
}

/// A command's report as one JSON object on stdout.
fn print_json(report: &impl serde::Serialize) {
    println!(
        "{}",
        serde_json::to_value(report).expect("report serializes")
    );
}

fn warn(json: bool, warnings: &[String]) {
    if !json {
        for w in warnings {
            eprintln!("warning: {w}");
        }
    }
}

fn inspect(path: &Path, json: bool, reorient: bool) -> Result<()> {
    let (loaded, report) = load_mesh(path, ValidationOptions { reorient })?;
    let mesh = &loaded.mesh;
    let (lo, hi) = mesh.bounding_box();
    let vols: Vec<f64> = (0..mesh.num_tets())
        .map(|t| mesh.signed_volume(t))
        .collect();
    let min_vol = vols.iter().copied().fold(f64::INFINITY, f64::min);
    let out = json!({
        "file": path,
        "vertices": mesh.num_vertices(),
        "tets": mesh.num_tets(),
        "volume": vols.iter().sum::<f64>(),
        "boundary_faces": boundary_faces(mesh).len(),
        "components": connected_components(mesh).1,
        "bounding_box": { "min": lo, "max": hi },
        "min_tet_volume": min_vol,
        "flipped_tets": report.flipped_tets,
        "removed_vertices": report.removed_vertices,
        "warnings": report.warnings,
    });
    if json {
        println!("{out}");
    } else {
        warn(false, &report.warnings);
        println!("{}", path.display());
        for k in [
            "vertices",
            "tets",
            "volume",
            "boundary_faces",
            "components",
            "min_tet_volume",
        ] {
            println!("  {k:16} {}", out[k]);
        }
        println!("  bounding box     {:?} .. {:?}", lo, hi);
    }
    Ok(())
}

fn simulate(path: &Path, json: bool, out: Option<PathBuf>) -> Result<()> {
    let mut scene = Scene::load(path)?;
    if let Some(o) = out {
        scene.spec.output.dir = o;
    }
    let report = run_scene(&scene, |_| {}, &progress_bar(json))?;
    if json {
        println!(
            "{}",
            serde_json::to_string(&report).expect("report serializes")
        );
    } else {
        warn(false, &report.warnings);
        if let Some(a) = &report.auto_subspace {
            println!(
                "modes = \"auto\": {} modes, {} clusters (error {:.3} <= {} on a {}-step full-space reference; {} settings tried in {:.1} s)",
                a.modes,
                a.clusters,
                a.trajectory_rel_error,
                a.target_error,
                a.reference_steps,
                a.settings_tried,
                a.seconds
            );
        }
        println!(
            "{} steps on {} vertices / {} tets: precompute {:.3} s, median step {:.4} s, total {:.3} s",
            report.steps,
            report.vertices,
            report.tets,
            report.seconds.precompute,
            report.seconds.per_step_median,
            report.seconds.total
        );
        println!(
            "{} frames written to {}",
            report.frames,
            report.output_dir.display()
        );
    }
    Ok(())
}

const DEMO_SCENE: &str = include_str!("../data/demo_beam.toml");
const RIG_DEMO_SCENE: &str = include_str!("../data/demo_rig.toml");

/// The rigged bar: the vertical motion of the top middle of the bar, as the rig moves it and
/// with the secondary motion added, plotted to `rig_jiggle.png`.
fn rig_demo(out: &Path, json: bool) -> Result<()> {
    let mut scene = Scene::from_str(RIG_DEMO_SCENE, Path::new("data/demo_rig.toml"))?;
    scene.spec.output.dir = out.to_path_buf();
    let mut probe = 0usize;
    let (mut rig_z, mut total_z) = (Vec::new(), Vec::new());
    let report = run_scene(
        &scene,
        |view| {
            if view.step == 0 {
                let rest = view.sim.positions();
                let d = |v: usize| {
                    (rest[3 * v] - 0.5).powi(2)
                        + (rest[3 * v + 1] - 0.1).powi(2)
                        + (rest[3 * v + 2] - 0.2).powi(2)
                };
                probe = (0..rest.len() / 3)
                    .min_by(|&a, &b| d(a).total_cmp(&d(b)))
                    .unwrap_or(0);
            }
            let (u, uc) = (view.sim.displacement(), view.sim.secondary_displacement());
            total_z.push((view.time, u[3 * probe + 2]));
            rig_z.push((view.time, u[3 * probe + 2] - uc[3 * probe + 2]));
        },
        &progress_bar(json),
    )?;
    let png = out.join("rig_jiggle.png");
    romflex::plot::line_plot(
        &png,
        "romflex rig demo: middle of the bar, rig alone and with secondary motion",
        "time (s)",
        "vertical displacement (m)",
        &[
            romflex::plot::Series {
                name: "rig (linear blend skinning)",
                points: &rig_z,
            },
            romflex::plot::Series {
                name: "rig + secondary motion",
                points: &total_z,
            },
        ],
    )?;
    let after_stop = total_z
        .iter()
        .zip(&rig_z)
        .filter(|(a, _)| a.0 > 1.0)
        .map(|(a, b)| (a.1 - b.1).abs())
        .fold(0.0, f64::max);
    let summary = format!(
        "rig demo: {} steps of a {}-tet bar in {:.2} s (median step {:.3} ms); jiggle after the rig stops up to {after_stop:.4} m",
        report.steps,
        report.tets,
        report.seconds.total,
        1e3 * report.seconds.per_step_median,
    );
    // The same table and pictures as the tail demo: full space, skinning, POD of another motion.
    let bar = progress_bar(json);
    let compared = romflex::demo::run_case(&romflex::demo::bar(), out, |stage| {
        bar.set_message(stage.to_string());
        bar.tick();
    })?;
    bar.finish_and_clear();
    if json {
        let mut v = serde_json::to_value(&report).expect("report serializes");
        v["plot"] = json!(png);
        v["max_secondary_after_stop"] = json!(after_stop);
        v["runs"] = serde_json::to_value(&compared.runs).expect("runs serialize");
        v["files"] = json!(compared.files);
        println!("{v}");
    } else {
        println!("{summary}");
        println!("frames:  {}/frames.pvd (open in ParaView)", out.display());
        println!("plot:    {}", png.display());
        print_demo_table(&compared);
    }
    Ok(())
}

/// A demo's report: JSON with the plot and one extra number, or a summary line and where the
/// frames and the plot are.
fn print_demo(
    report: &romflex::run::RunReport,
    json: bool,
    out: &Path,
    png: &Path,
    extra: (&str, f64),
    summary: &str,
) {
    if json {
        let mut v = serde_json::to_value(report).expect("report serializes");
        v["plot"] = json!(png);
        v[extra.0] = json!(extra.1);
        println!("{v}");
    } else {
        println!("{summary}");
        println!("frames:  {}/frames.pvd (open in ParaView)", out.display());
        println!("plot:    {}", png.display());
    }
}

fn tune(
    scene: &Path,
    target: f64,
    budget_ms: Option<f64>,
    reference: Option<&Path>,
    exhaustive: bool,
    write: Option<&Path>,
    json: bool,
) -> Result<()> {
    let scene = Scene::load(scene)?;
    let bar = progress_bar(json);
    let report = romflex::tune::tune(&scene, target, budget_ms, reference, exhaustive, |m| {
        bar.set_message(m.to_string());
        bar.tick();
    })?;
    bar.finish_and_clear();
    if let (Some(path), Some(snippet)) = (write, &report.snippet) {
        write_file(path, snippet.as_bytes())?;
    }
    if json {
        print_json(&report);
        return Ok(());
    }
    println!(
        "{:>6} {:>9} {:>6} {:>10} {:>9} {:>12}",
        "modes", "clusters", "dim", "traj. err", "ms/step", "cost"
    );
    for c in &report.evaluated {
        println!(
            "{:>6} {:>9} {:>6} {:>10.4} {:>9.3} {:>12.0}",
            c.modes, c.clusters, c.dim, c.trajectory_rel_error, c.ms_per_step, c.cost
        );
    }
    println!(
        "searched {} settings in {:.2} s (reference {:.2} s, eigensolve {:.2} s)",
        report.evaluated.len(),
        report.search_s,
        report.reference_s,
        report.eigensolve_s
    );
    match (&report.chosen, &report.snippet) {
        (Some(c), Some(snippet)) => {
            println!(
                "chosen: {} modes, {} clusters: error {:.4} ≤ {target}, {:.3} ms/step",
                c.modes, c.clusters, c.trajectory_rel_error, c.ms_per_step
            );
            print!("{snippet}");
        }
        _ => println!("no setting of the grids meets error {target}"),
    }
    if let (Some(best), Some(r)) = (&report.exhaustive_best, report.cost_ratio_to_exhaustive) {
        println!(
            "exhaustive ({} settings, {:.2} s): best {} modes, {} clusters; the search's choice costs {r:.3}× it",
            report.exhaustive_settings,
            report.exhaustive_s.unwrap_or(0.0),
            best.modes,
            best.clusters
        );
    }
    Ok(())
}

fn optimize_gait(path: &Path, opts: &romflex::gait::OptimizeOptions, json: bool) -> Result<()> {
    let scene = Scene::load(path)?;
    let bar = if json || !std::io::stderr().is_terminal() {
        indicatif::ProgressBar::hidden()
    } else {
        let bar = indicatif::ProgressBar::new(opts.generations as u64);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} generations  {elapsed} (eta {eta})  {msg}",
        ) {
            bar.set_style(style);
        }
        bar
    };
    let report = romflex::gait::scene::optimize_scene(&scene, opts, |g| {
        bar.set_message(format!("best {:.4} m ({:.2} s)", g.best_so_far, g.seconds));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    if json {
        print_json(&report);
        return Ok(());
    }
    let gen_s: Vec<f64> = report.generations.iter().map(|g| g.seconds).collect();
    let mean_gen = gen_s.iter().sum::<f64>() / gen_s.len().max(1) as f64;
    println!(
        "{} vertices / {} tets, {} actuated modes, {} steps of {} s per rollout (precompute {:.2} s)",
        report.vertices, report.tets, report.modes, report.steps, report.dt, report.precompute_s
    );
    for (name, r) in [
        ("scene's gait", &report.initial),
        ("best gait", &report.best),
    ] {
        println!(
            "{name:<13} travel {:+.3} m ({:+.2} body lengths), alignment {:.3}, objective {:+.4}, \
             {:.3} ms/step, {} unconverged steps",
            r.displacement,
            r.body_lengths,
            r.alignment,
            r.objective,
            r.ms_per_step,
            r.unconverged_steps
        );
    }
    println!(
        "{} generations × {} rollouts: {:.2} s per generation, {:.1} s in all, {} evaluations",
        report.generations.len(),
        opts.population,
        mean_gen,
        report.search_s,
        report.evaluations
    );
    println!("wrote {}", report.output_dir.display());
    Ok(())
}

fn swing(
    path: &Path,
    integrators: &[String],
    steps: Option<usize>,
    (modes, clusters): (&[usize], &[usize]),
    json: bool,
) -> Result<()> {
    let scene = Scene::load(path)?;
    let integrators: Vec<romflex::scene::Integrator> = integrators
        .iter()
        .map(|name| {
            serde_json::from_value(json!(name)).map_err(|_| {
                Error::param(
                    "integrators",
                    format!("unknown integrator `{name}` (full | reduced | mfem | reduced-fem)"),
                )
            })
        })
        .collect::<Result<_>>()?;
    let steps = steps.unwrap_or(scene.spec.solve.steps);
    let report = romflex::swing::swing_sweep(&scene, &integrators, steps, modes, clusters)?;
    if json {
        print_json(&report);
        return Ok(());
    }
    println!(
        "{} vertices / {} tets ({} in the stiff part), {} steps of {} s",
        report.vertices, report.tets, report.stiff_vertices, report.steps, report.dt
    );
    for r in &report.runs {
        let amps: Vec<String> = r.amplitudes_deg.iter().map(|a| format!("{a:.1}")).collect();
        println!(
            "{:<12} dim {:>4}, {:>4} points: {:.3} ms/step (precompute {:.2} s), {} unconverged; \
             amplitudes {} deg; peak |L| {:.4e}; energy change {:+.3}; stiff part turned {:.1} deg{}",
            format!("{:?}", r.integrator),
            r.dim,
            r.cubature_points,
            r.ms_per_step,
            r.precompute_s,
            r.unconverged_steps,
            amps.join(" -> "),
            r.peak_angular_momentum,
            r.energy_change,
            r.stiff_rotation_deg,
            r.trajectory_error
                .map_or(String::new(), |e| format!("; error vs full {e:.3}"))
        );
    }
    Ok(())
}

/// The tail demo (`romflex::demo`), or the same on the user's mesh: its table, or its report
/// as JSON.
fn tail_demo(out: &Path, json: bool, mesh: Option<&Path>) -> Result<()> {
    let bar = progress_bar(json);
    let mut stage = |stage: &str| {
        bar.set_message(stage.to_string());
        bar.tick();
    };
    let case = match mesh {
        Some(m) => romflex::demo::own_mesh::case(m, out, true, &mut stage)?,
        None => romflex::demo::tail(),
    };
    let report = romflex::demo::run_case(&case, out, &mut stage)?;
    bar.finish_and_clear();
    if json {
        print_json(&report);
        return Ok(());
    }
    print_demo_table(&report);
    Ok(())
}

/// A demo case's table and the files it wrote.
fn print_demo_table(report: &romflex::demo::DemoReport) {
    println!(
        "romflex demo: {} ({} vertices, {} tets), {} steps of {} s, secondary motion against full space",
        report.shape, report.vertices, report.tets, report.steps, report.dt
    );
    println!(
        "{:<22} {:>5} {:>14} {:>10} {:>9} {:>11} {:>12}",
        "kind", "dim", "precompute s", "ms/step", "speed-up", "traj. error", "unconverged"
    );
    for r in &report.runs {
        println!(
            "{:<22} {:>5} {:>14.3} {:>10.3} {:>8.1}x {:>11.3} {:>12}",
            r.kind,
            r.dim,
            r.precompute_s,
            r.ms_per_step,
            r.speedup,
            r.trajectory_error,
            r.unconverged_steps
        );
    }
    println!(
        "POD's training run (another motion, full space): {:.2} s, offline",
        report.pod_training_s
    );
    if let Some(m) = &report.neural_model {
        println!("neural field: {m}");
    }
    for f in &report.files {
        println!("wrote {}", f.display());
    }
}

fn demo(out: &Path, json: bool) -> Result<()> {
    let mut scene = Scene::from_str(DEMO_SCENE, Path::new("data/demo_beam.toml"))?;
    scene.spec.output.dir = out.to_path_buf();
    let mut tip: Vec<(f64, f64)> = Vec::new();
    let mut tip_vertices: Vec<usize> = Vec::new();
    let mut energy: Vec<(f64, f64)> = Vec::new();
    let report = run_scene(
        &scene,
        |view| {
            if view.step == 0 {
                let rest = view.sim.positions();
                let xmax = rest
                    .chunks_exact(3)
                    .map(|p| p[0])
                    .fold(f64::NEG_INFINITY, f64::max);
                tip_vertices = (0..rest.len() / 3)
                    .filter(|&v| rest[3 * v] >= xmax - 1e-9)
                    .collect();
            }
            let u = view.sim.displacement();
            let z =
                tip_vertices.iter().map(|&v| u[3 * v + 2]).sum::<f64>() / tip_vertices.len() as f64;
            tip.push((view.time, z));
            if let Ok(Some(e)) = view.sim.total_energy() {
                energy.push((view.time, e));
            }
        },
        &progress_bar(json),
    )?;
    let png = out.join("tip_deflection.png");
    romflex::plot::line_plot(
        &png,
        "romflex demo: cantilever tip deflection (stable Neo-Hookean, implicit Euler)",
        "time (s)",
        "tip displacement z (m)",
        &[romflex::plot::Series {
            name: "tip z",
            points: &tip,
        }],
    )?;
    romflex::plot::line_plot(
        &out.join("energy.png"),
        "romflex demo: energy (kinetic + elastic - gravity work); implicit Euler dissipates it",
        "time (s)",
        "energy (J)",
        &[romflex::plot::Series {
            name: "total energy",
            points: &energy,
        }],
    )?;
    let csv: String = std::iter::once("time,tip_z,energy\n".to_string())
        .chain(
            tip.iter()
                .zip(&energy)
                .map(|((t, z), (_, e))| format!("{t},{z},{e}\n")),
        )
        .collect();
    write_file(&out.join("tip_deflection.csv"), csv.as_bytes())?;
    let lowest = tip.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    let summary = format!(
        "demo: {} steps of a {}-tet beam in {:.2} s (median step {:.1} ms); lowest tip z = {lowest:.4} m",
        report.steps,
        report.tets,
        report.seconds.total,
        1e3 * report.seconds.per_step_median,
    );
    print_demo(
        &report,
        json,
        out,
        &png,
        ("max_tip_deflection", -lowest),
        &summary,
    );
    Ok(())
}

/// `romflex render`: the scene run with picture formats only.
fn render(scene: &Path, formats: &[String], out: Option<PathBuf>) -> Result<()> {
    use romflex::scene::OutputFormat;
    let mut scene = Scene::load(scene)?;
    let mut chosen = Vec::new();
    for f in formats {
        chosen.push(match f.as_str() {
            "gif" => OutputFormat::Gif,
            "png" => OutputFormat::Png,
            "gltf" | "glb" => OutputFormat::Gltf,
            other => {
                return Err(Error::param(
                    "formats",
                    format!("{other:?} is not one of gif, png, gltf"),
                ));
            }
        });
    }
    scene.spec.output.formats = chosen;
    if let Some(o) = out {
        scene.spec.output.dir = o;
    }
    let report = run_scene(&scene, |_| {}, &progress_bar(false))?;
    println!(
        "rendered {} frames of {} steps to {}",
        report.frames,
        report.steps,
        report.output_dir.display()
    );
    Ok(())
}

fn convert(input: &Path, output: &Path, reorient: bool) -> Result<()> {
    let (loaded, report) = load_mesh(input, ValidationOptions { reorient })?;
    warn(false, &report.warnings);
    let m = &loaded.mesh;
    if output.extension().is_some_and(|e| e == "glb") {
        // The boundary surface as a one-frame glTF (the rest shape).
        let surface = {
            let mut s = romflex::output::Surface::of(m);
            let x: Vec<f64> = m.vertices.iter().flatten().copied().collect();
            s.push(0.0, &x);
            s
        };
        romflex::io::gltf::write_glb(
            output,
            &romflex::io::gltf::SurfaceAnimation {
                faces: &surface.faces,
                frames: &surface.frames,
                times: &surface.times,
                color: [0.75, 0.78, 0.85, 1.0],
                texture: None,
            },
        )?;
        println!(
            "wrote {} ({} surface vertices, {} triangles)",
            output.display(),
            surface.vertices.len(),
            surface.faces.len()
        );
        return Ok(());
    }
    let text = match output.extension().and_then(|e| e.to_str()) {
        Some("mesh") => medit::write(m, loaded.labels.as_deref()),
        Some("msh") => gmsh::write_v22_ascii(m),
        Some("node") | Some("ele") => {
            let (node, ele) = romflex::mesh::io::tetgen::write(m, loaded.labels.as_deref());
            write_file(&output.with_extension("node"), node.as_bytes())?;
            ele
        }
        Some("vtu") => {
            let labels: Vec<i32> = loaded
                .labels
                .clone()
                .unwrap_or_else(|| vec![0; m.num_tets()]);
            vtu::write(m, &m.vertices, &[], &[vtu::Field::Int("label", &labels)])
        }
        Some("obj") => obj::write_boundary(m, &m.vertices),
        _ => {
            return Err(Error::Unsupported(format!(
                "{}: output must end in .mesh, .msh, .node/.ele, .vtu, .obj or .glb",
                output.display()
            )));
        }
    };
    let output = if output.extension().is_some_and(|e| e == "node") {
        output.with_extension("ele")
    } else {
        output.to_path_buf()
    };
    write_file(&output, text.as_bytes())?;
    println!(
        "wrote {} ({} vertices, {} tets)",
        output.display(),
        m.num_vertices(),
        m.num_tets()
    );
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Inspect {
            mesh,
            json,
            reorient,
        } => inspect(&mesh, json, reorient),
        Command::Simulate { scene, json, out } => simulate(&scene, json, out),
        Command::Demo {
            out,
            json,
            rig,
            beam,
            mesh,
        } => {
            if rig {
                rig_demo(&out, json)
            } else if beam {
                demo(&out, json)
            } else {
                tail_demo(&out, json, mesh.as_deref())
            }
        }
        Command::Optimize {
            scene,
            generations,
            population,
            seed,
            sigma,
            json,
        } => optimize_gait(
            &scene,
            &romflex::gait::OptimizeOptions {
                generations,
                population,
                seed,
                sigma,
            },
            json,
        ),
        Command::Swing {
            scene,
            integrators,
            steps,
            modes,
            clusters,
            json,
        } => swing(&scene, &integrators, steps, (&modes, &clusters), json),
        Command::Tune {
            scene,
            target_error,
            budget_ms,
            reference,
            exhaustive,
            write,
            json,
        } => tune(
            &scene,
            target_error,
            budget_ms,
            reference.as_deref(),
            exhaustive,
            write.as_deref(),
            json,
        ),
        Command::Bench {
            scene,
            modes,
            kinds,
            clusters,
            plot,
            reference,
            no_budget,
            crom_model,
            cluster_rotations,
            vibration_modes,
            json,
        } => bench(
            &scene,
            &kinds,
            &modes,
            &clusters,
            &plot,
            romflex::bench::SweepOptions {
                reference: reference.as_deref(),
                budget: !no_budget,
                crom_model: crom_model.as_deref(),
                rotations: &cluster_rotations
                    .iter()
                    .map(|&r| r.into())
                    .collect::<Vec<_>>(),
                vibration_modes,
            },
            json,
        ),
        Command::Train {
            config,
            json,
            resume,
        } => train(&config, json, resume),
        Command::Render {
            scene,
            formats,
            out,
        } => render(&scene, &formats, out),
        Command::Convert {
            input,
            output,
            reorient,
        } => convert(&input, &output, reorient),
        Command::Modes {
            mesh,
            kind,
            count,
            youngs,
            poisson,
            density,
            json,
            reorient,
            cache,
            cache_format,
            out,
            consistent_mass,
        } => {
            let material = romflex::fem::Material {
                youngs,
                poisson,
                density,
            };
            modes(
                &mesh,
                kind,
                count,
                material,
                json,
                reorient,
                cache.as_deref(),
                cache_format,
                out.as_deref(),
                consistent_mass,
            )
        }
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
