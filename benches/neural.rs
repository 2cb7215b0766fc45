//! Neural subspace benchmark (release, feature `train`): LiCROM training throughput and wall
//! time to a stated loss on a ~10k-vertex bar, then the online step of the reduced integrator
//! with the trained field against displacement eigenmodes of the same dimension and clusters,
//! in the same process. Snapshots are combinations of the bar's 24 lowest displacement modes
//! with decaying, randomly phased amplitudes (the motion of linear modal dynamics), which is
//! what a 10k-vertex training set costs in seconds instead of the minutes of full-space runs.
//! Run: `cargo bench --features train --bench neural`.

use romflex::scene::reduced::{build_clusters, build_subspace};
use romflex::scene::{Scene, SubspaceKind, prepare};
use romflex_training::Activation;
use romflex_training::field::FieldConfig;
use romflex_training::licrom::{Checkpoints, Schedule, TrainingSet, train};
use std::path::Path;
use std::time::Instant;

const K: usize = 20;
const TARGET_LOSS: f64 = 1e-2;

fn scene_text(kind: &str, model: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.2, 0.2], cells = [60, 12, 12] }}
[material]
model = "arap"
youngs = 1e5
poisson = 0.3
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
integrator = "reduced"
dt = 0.01
steps = 200
tol = 1e-8
max_iters = 30
gravity = [0.0, 0.0, -9.81]
[subspace]
kind = "{kind}"
modes = {K}
clusters = 100
{model}
"#
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median ms per step, precompute seconds, mean iterations per step.
fn steps_ms(scene: &Scene, kind: SubspaceKind) -> (f64, f64, f64) {
    let prep = prepare(scene).unwrap();
    let t = Instant::now();
    let sub = build_subspace(&prep, &scene.spec, kind, K, None, None, 0).unwrap();
    let cl = build_clusters(&prep, &sub, 100, 0).unwrap();
    let mut sim = prep
        .reduced_sim(sub.basis.clone(), &cl, scene.spec.sim_config())
        .unwrap();
    let pre = t.elapsed().as_secs_f64();
    let mut times = Vec::new();
    let mut iters = 0;
    for _ in 0..scene.spec.solve.steps {
        let t = Instant::now();
        iters += sim.step().unwrap().iterations;
        times.push(t.elapsed().as_secs_f64());
    }
    (
        median(times) * 1e3,
        pre,
        iters as f64 / scene.spec.solve.steps as f64,
    )
}

fn main() {
    let dir = std::env::temp_dir().join("romflex-bench-neural");
    std::fs::create_dir_all(&dir).unwrap();
    let eig = Scene::from_str(&scene_text("displacement", ""), Path::new("bar.toml")).unwrap();
    let prep = prepare(&eig).unwrap();
    let n = prep.mesh.num_vertices();
    println!("bar: {n} vertices, {} tets", prep.mesh.num_tets());

    // Snapshots from 24 displacement modes.
    let t = Instant::now();
    let modes = build_subspace(
        &prep,
        &eig.spec,
        SubspaceKind::Displacement,
        24,
        None,
        None,
        0,
    )
    .unwrap();
    let b = modes.basis.to_dense();
    let mut state = 0x1234_5678u64;
    let mut rnd = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut frames: Vec<Vec<f64>> = Vec::new();
    for _ in 0..160 {
        let z: Vec<f64> = (0..24)
            .map(|j| (2.0 * rnd() - 1.0) * 0.02 / (1.0 + j as f64))
            .collect();
        frames.push(
            (0..3 * n)
                .map(|r| (0..24).map(|j| b[(r, j)] * z[j]).sum())
                .collect(),
        );
    }
    let geom = romflex::fem::ElementGeometry::new(&prep.mesh).unwrap();
    let weights =
        romflex::fem::mass::lumped_vertex_masses(&prep.mesh, &geom, &prep.materials.density());
    println!(
        "snapshots: 160 frames in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    // The floor: the best k-dimensional subspace of these snapshots (POD) leaves this much.
    let snap = faer::Mat::<f64>::from_fn(3 * n, frames.len(), |r, f| frames[f][r]);
    let dof_mass: Vec<f64> = weights.iter().flat_map(|&m| [m; 3]).collect();
    let floor = 1.0
        - romflex::subspace::pod::pod(&snap, &dof_mass, K)
            .unwrap()
            .captured_energy[K - 1];
    println!("POD floor of the relative loss at k = {K}: {floor:.3e}");
    let set = TrainingSet {
        points: prep.mesh.vertices.clone(),
        weights,
        frames,
    };

    // LiCROM's network: 5 ELU layers of width 60, k = 20.
    let field = FieldConfig {
        k: K,
        width: 60,
        depth: 5,
        activation: Activation::Elu,
    };
    let schedule = Schedule {
        epochs: 30,
        batch_points: 2048,
        batch_frames: 32,
        learning_rate: 2e-3,
        final_learning_rate: 2e-4,
        smoothness: 0.0,
        ridge: 1e-6,
        device: Default::default(),
        seed: 0,
    };
    let started = Instant::now();
    let mut reached: Option<(usize, f64)> = None;
    let trained = train(&set, &field, &schedule, &Checkpoints::default(), |p| {
        if reached.is_none() && p.last.loss <= TARGET_LOSS {
            reached = Some((p.epoch + 1, started.elapsed().as_secs_f64()));
        }
        println!("  epoch {:>3}: loss {:.3e}", p.epoch + 1, p.last.loss);
    })
    .unwrap();
    println!(
        "training (5 x 60 ELU, k = {K}, 2048 points x 32 frames per batch): {:.1} s, \
         {:.3e} point-frames/s, final loss {:.3e}",
        trained.seconds,
        trained.samples_per_second,
        trained.history.last().unwrap().loss
    );
    match reached {
        Some((e, s)) => println!("loss <= {TARGET_LOSS:e} after {e} epochs, {s:.1} s"),
        None => println!(
            "loss {TARGET_LOSS:e} not reached in {} epochs",
            schedule.epochs
        ),
    }
    let model = dir.join("bar_field.json");
    trained.weights.save(&model).unwrap();

    // Online: the same integrator, k and clusters on both bases.
    let neural = Scene::from_str(
        &scene_text("neural", &format!("model = \"{}\"", model.display())),
        Path::new("bar.toml"),
    )
    .unwrap();
    let (e_ms, e_pre, e_it) = steps_ms(&eig, SubspaceKind::Displacement);
    let (n_ms, n_pre, n_it) = steps_ms(&neural, SubspaceKind::Neural);
    println!(
        "online, k = {K}, 100 clusters: eigenmodes {e_ms:.3} ms/step ({e_it:.1} its, \
         {:.1} µs/it, precompute {e_pre:.2} s); neural {n_ms:.3} ms/step ({n_it:.1} its, \
         {:.1} µs/it, precompute {n_pre:.2} s); step ratio {:.2}, per-iteration ratio {:.2}",
        1e3 * e_ms / e_it,
        1e3 * n_ms / n_it,
        n_ms / e_ms,
        (n_ms / n_it) / (e_ms / e_it)
    );
}
