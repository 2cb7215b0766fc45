//! Neural subspaces trained end to end (feature `train`): snapshots from full-space runs of a
//! pinned bar under varied loads, a LiCROM field trained on them, and the field against POD of
//! the same dimension — on held-out motion of the training mesh, and carried to a finer remesh
//! and to the bar with a slot cut through it, where POD needs interpolation. Also the reduced
//! integrator on the new meshes against full-space runs there, and `romflex train` end to end.
#![cfg(feature = "train")]

mod common;
use common::{load, romflex};
use faer::Mat;
use romflex::bench::{projection_relative_error, trajectory_relative_error};
use romflex::fem::operators::vertex_mass_operator;
use romflex::fem::{ElementGeometry, mass};
use romflex::neural::{BarycentricMap, neural_basis};
use romflex::scene::reduced::{BuiltSubspace, build_clusters, full_space_run};
use romflex::sim::MassKind;
use romflex::subspace::pod::pod;
use romflex::subspace::{DenseBasis, Subspace};
use romflex_training::Activation;
use romflex_training::field::FieldConfig;
use romflex_training::licrom::{Checkpoints, Schedule, TrainingSet, train};
use std::sync::Arc;

fn scene(cells: &str, carve: &str, load_: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.2, 0.2], cells = {cells} }}
{carve}
[material]
model = "arap"
youngs = 2e5
poisson = 0.35
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
{load_}
[solve]
kind = "dynamic"
dt = 0.01
steps = 40
integrator = "full"
"#
    )
}

const TRAIN_LOADS: [&str; 4] = [
    "[[force]]\naxis = \"x\"\nabove = 0.99\ntotal = [0.0, 0.0, -6.0]",
    "[[force]]\naxis = \"x\"\nabove = 0.99\ntotal = [0.0, 5.0, 0.0]",
    "[[force]]\naxis = \"x\"\nabove = 0.99\ntotal = [4.0, 0.0, 3.0]",
    "[initial]\nvelocity = [0.0, -0.3, 0.4]",
];
const HELD_OUT: &str = "[[force]]\naxis = \"x\"\nabove = 0.99\ntotal = [0.0, -3.0, 4.0]";
const COARSE: &str = "[12, 3, 3]";
const FINE: &str = "[18, 5, 5]";
const SLOT: &str = "carve = [{ min = [0.4, -1.0, 0.06], max = [0.6, 1.0, 0.14] }]";

struct Mesh {
    prep: romflex::body::Body,
    spec: romflex::scene::SceneSpec,
    dof_mass: Vec<f64>,
}

fn mesh_of(text: &str) -> Mesh {
    let (scene, prep) = load(text);
    let geom = ElementGeometry::new(&prep.mesh).unwrap();
    let dof_mass = mass::lumped_vertex_masses(&prep.mesh, &geom, &prep.materials.density())
        .iter()
        .flat_map(|&m| [m; 3])
        .collect();
    Mesh {
        prep,
        spec: scene.spec,
        dof_mass,
    }
}

fn frames(text: &str) -> (Mesh, Mat<f64>) {
    let m = mesh_of(text);
    let run = full_space_run(&m.prep, &m.spec, m.spec.solve.steps).unwrap();
    (m, run.frames)
}

fn projection(m: &Mesh, basis: &dyn Subspace, truth: &Mat<f64>) -> f64 {
    let geom = ElementGeometry::new(&m.prep.mesh).unwrap();
    let op = vertex_mass_operator(
        &m.prep.mesh,
        &geom,
        &m.prep.materials.density(),
        MassKind::Lumped,
    );
    projection_relative_error(basis, op.as_ref(), truth, &m.dof_mass).unwrap()
}

/// The reduced integrator on `basis` against the full-space frames of the same scene.
fn reduced_error(text: &str, basis: DenseBasis, truth: &Mat<f64>) -> f64 {
    let text = text.replace("integrator = \"full\"", "integrator = \"reduced\"")
        + "[subspace]\nkind = \"pod\"\nmodes = 8\n";
    let m = mesh_of(&text);
    let basis: Arc<dyn Subspace> = Arc::new(basis);
    let (features, feature_dim) = romflex::cubature::basis_features(basis.as_ref());
    let built = BuiltSubspace {
        basis: basis.clone(),
        features,
        feature_dim,
        seconds: 0.0,
        from_cache: false,
    };
    let clusters = build_clusters(&m.prep, &built, 60, 0).unwrap();
    let mut sim = m
        .prep
        .reduced_sim(basis, &clusters, m.spec.sim_config())
        .unwrap();
    let mut out = Mat::<f64>::zeros(truth.nrows(), truth.ncols());
    for s in 0..truth.ncols() {
        sim.step().unwrap();
        let u = sim.displacement();
        for i in 0..u.len() {
            out[(i, s)] = u[i];
        }
    }
    trajectory_relative_error(truth, &out, &m.dof_mass)
}

#[test]
fn neural_field_rivals_pod_and_beats_it_on_other_meshes() {
    let k = 8;
    // Training snapshots on the coarse bar.
    let mut train_frames = Vec::new();
    let mut coarse = None;
    for l in TRAIN_LOADS {
        let (m, f) = frames(&scene(COARSE, "", l));
        train_frames.push(f);
        coarse = Some(m);
    }
    let coarse = coarse.unwrap();
    let n3 = coarse.dof_mass.len();
    let total: usize = train_frames.iter().map(|f| f.ncols()).sum();
    let mut all = Mat::<f64>::zeros(n3, total);
    let mut c = 0;
    for f in &train_frames {
        for s in 0..f.ncols() {
            for i in 0..n3 {
                all[(i, c)] = f[(i, s)];
            }
            c += 1;
        }
    }
    let set = TrainingSet {
        points: coarse.prep.mesh.vertices.clone(),
        weights: coarse.dof_mass.iter().step_by(3).copied().collect(),
        frames: (0..total)
            .map(|s| all.col(s).iter().copied().collect())
            .collect(),
    };
    let field = FieldConfig {
        k,
        width: 48,
        depth: 3,
        // A low-frequency SIREN: with ω₀ = 30 it fits the training vertices as well but
        // oscillates between them (projection error 0.36 on the finer remesh, measured); ELU
        // transfers but fits the training motion worse in the same epochs (3.3e-3 held out).
        activation: Activation::Siren { omega0: 5.0 },
    };
    let schedule = Schedule {
        epochs: 3000,
        batch_points: 512,
        batch_frames: 40,
        learning_rate: 3e-3,
        final_learning_rate: 1e-5,
        smoothness: 0.0,
        ridge: 1e-6,
        device: Default::default(),
        seed: 1,
    };
    let trained = train(&set, &field, &schedule, &Checkpoints::default(), |_| {}).unwrap();
    let weights = trained.weights;
    eprintln!(
        "training: loss {:.3e} -> {:.3e} in {:.1} s ({:.3e} point-frames/s)",
        trained.history[0].loss,
        trained.history.last().unwrap().loss,
        trained.seconds,
        trained.samples_per_second
    );
    let pinned_of = |m: &Mesh| m.prep.pinned.clone();

    // Held-out motion on the training mesh.
    let pod_basis = pod(&all, &coarse.dof_mass, k).unwrap().basis;
    let (held, held_frames) = frames(&scene(COARSE, "", HELD_OUT));
    let neural = neural_basis(
        &weights,
        &held.prep.mesh.vertices,
        &held.dof_mass,
        Some(&pinned_of(&held)),
    )
    .unwrap();
    let e_neural = projection(&held, &neural, &held_frames);
    let e_pod = projection(&held, &pod_basis, &held_frames);
    eprintln!("held out, training mesh: neural {e_neural:.3e}, POD {e_pod:.3e}");
    assert!(
        e_neural <= 2.0 * e_pod,
        "neural {e_neural:e} vs POD {e_pod:e}"
    );

    // Other meshes of the shape: the field is evaluated there; POD is interpolated. Beside the
    // comparison (a thin margin: 3.6e-3 vs 4.1e-3 and 1.07e-2 vs 1.11e-2 in projection on
    // 2026-12-15, with deterministic training), absolute bounds at about twice the measured
    // neural errors, projection and reduced run against the full-space run.
    for (name, text, bounds) in [
        ("finer remesh", scene(FINE, "", HELD_OUT), (7e-3, 5.5e-2)),
        ("slot cut", scene(FINE, SLOT, HELD_OUT), (2.2e-2, 6e-2)),
    ] {
        let (m, truth) = frames(&text);
        let pinned = pinned_of(&m);
        let neural =
            neural_basis(&weights, &m.prep.mesh.vertices, &m.dof_mass, Some(&pinned)).unwrap();
        let map = BarycentricMap::new(&coarse.prep.mesh, &m.prep.mesh.vertices).unwrap();
        let mut moved = map.apply(&pod_basis.columns);
        for (v, _) in pinned.iter().enumerate().filter(|(_, p)| **p) {
            for d in 0..3 {
                for j in 0..k {
                    moved[(3 * v + d, j)] = 0.0;
                }
            }
        }
        let pod_moved = pod(&moved, &m.dof_mass, k).unwrap().basis;
        let e_neural = projection(&m, &neural, &truth);
        let e_pod = projection(&m, &pod_moved, &truth);
        let sim_neural = reduced_error(&text, neural, &truth);
        let sim_pod = reduced_error(&text, pod_moved, &truth);
        eprintln!(
            "{name}: projection neural {e_neural:.3e} vs interpolated POD {e_pod:.3e}; \
             reduced simulation neural {sim_neural:.3e} vs POD {sim_pod:.3e}"
        );
        assert!(
            e_neural < e_pod,
            "{name}: neural {e_neural:e} vs POD {e_pod:e}"
        );
        assert!(
            sim_neural < sim_pod,
            "{name}: reduced runs off by {sim_neural:e} (neural) vs {sim_pod:e} (POD)"
        );
        assert!(
            e_neural < bounds.0 && sim_neural < bounds.1,
            "{name}: neural projection {e_neural:e}, reduced run {sim_neural:e}, bounds {bounds:?}"
        );
    }
}

#[test]
fn train_simulate_and_bench_from_the_command_line() {
    let dir = std::env::temp_dir().join(format!("romflex-train-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let bar = |load_: &str, integrator: &str, sub: &str| {
        format!(
            "[mesh]\nbox = {{ size = [1.0, 0.2, 0.2], cells = [6, 2, 2] }}\n[material]\n\
             model = \"arap\"\nyoungs = 1e5\npoisson = 0.3\ndensity = 1000.0\n[[pin]]\n\
             axis = \"x\"\nbelow = 0.0\n{load_}\n[solve]\nkind = \"dynamic\"\ndt = 0.01\n\
             steps = 12\nintegrator = \"{integrator}\"\n{sub}"
        )
    };
    std::fs::write(dir.join("a.toml"), bar(TRAIN_LOADS[0], "full", "")).unwrap();
    std::fs::write(dir.join("b.toml"), bar(TRAIN_LOADS[1], "full", "")).unwrap();
    std::fs::write(
        dir.join("train.toml"),
        r#"
[data]
scenes = ["a.toml", "b.toml"]
save_dataset = "snapshots.rfsnap"
[network]
k = 12
width = 16
depth = 2
activation = { kind = "siren", omega0 = 5.0 }
[schedule]
epochs = 40
learning_rate = 3e-3
[output]
model = "out/field.json"
checkpoints = "out/checkpoints"
checkpoint_every = 10
loss_plot = "out/loss.png"
"#,
    )
    .unwrap();
    let (code, out, err) = romflex(&["train", "train.toml", "--json"], &dir);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["sequences"], 2);
    assert_eq!(v["frames"], 24);
    assert_eq!(v["epochs_run"], 40);
    let (first, last) = (
        v["first_loss"].as_f64().unwrap(),
        v["final_loss"].as_f64().unwrap(),
    );
    assert!(last < first, "loss {first} -> {last}");
    for f in [
        "out/field.json",
        "out/loss.png",
        "out/checkpoints/state.json",
        "snapshots.rfsnap",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    let set = romflex::neural::SnapshotSet::load(&dir.join("snapshots.rfsnap")).unwrap();
    assert_eq!(set.num_frames(), 24);
    // Resuming a finished run trains no further epochs and keeps the loss.
    let (code, out, err) = romflex(&["train", "train.toml", "--json", "--resume"], &dir);
    assert_eq!(code, 0, "{err}");
    let r: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(r["epochs_run"], 0);
    assert_eq!(r["final_loss"], v["final_loss"]);

    // A neural scene simulates with the reduced integrator.
    let sub = "[subspace]\nkind = \"neural\"\nmodel = \"out/field.json\"\nclusters = 10\n";
    std::fs::write(dir.join("n.toml"), bar(HELD_OUT, "reduced", sub)).unwrap();
    let (code, out, err) = romflex(&["simulate", "n.toml", "--json", "--out", "frames"], &dir);
    assert_eq!(code, 0, "{err}");
    let s: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(s["steps"], 12, "{s}");
    // Bench compares the three kinds at equal dimension (12: one skinning mode).
    let (code, out, err) = romflex(
        &[
            "bench",
            "n.toml",
            "--kinds",
            "neural,pod,skinning",
            "--modes",
            "12",
            "--clusters",
            "10",
            "--json",
            "--plot",
            "p.png",
        ],
        &dir,
    );
    assert_eq!(code, 0, "{err}");
    let b: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    let runs = b["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 3);
    // Bounds at about 2.5× what was measured on 2026-12-15 against the full-space run (neural
    // 0.080, POD 0.031, skinning 0.143; training is deterministic). POD here is built from the
    // reference itself, and says so.
    for ((run, kind), bound) in runs
        .iter()
        .zip(["neural", "pod", "skinning"])
        .zip([0.2, 0.08, 0.35])
    {
        assert_eq!(run["kind"], kind);
        assert_eq!(run["dim"], 12, "{run}");
        assert_eq!(run["in_sample"], kind == "pod", "{run}");
        let e = run["trajectory_rel_error"].as_f64().unwrap();
        assert!(e < bound, "{kind}: trajectory error {e} (bound {bound})");
    }
    // Bad config: both a dataset and scenes.
    std::fs::write(
        dir.join("bad.toml"),
        "[data]\nscenes = [\"a.toml\"]\ndataset = \"x\"\n[network]\nk = 2\n[schedule]\nepochs = 1\n[output]\nmodel = \"m.json\"\n",
    )
    .unwrap();
    let (code, _, err) = romflex(&["train", "bad.toml"], &dir);
    assert_eq!(code, 1);
    assert!(
        err.contains("exactly one of data.scenes and data.dataset"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn shape_space_train_and_simulate_from_the_command_line() {
    let dir = std::env::temp_dir().join(format!("romflex-shape-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("boxes.toml"),
        r#"
[family]
kind = "box"
size = [[0.8, 1.2], 0.5, 0.3]
[network]
kind = "shape_space"
functions = 5
width = 16
depth = 2
fourier_features = 4
[schedule]
steps = 30
shapes_per_batch = 2
points_per_shape = 128
[output]
model = "out/field.json"
checkpoints = "out/checkpoints"
checkpoint_every = 1
loss_plot = "out/loss.png"
"#,
    )
    .unwrap();
    let (code, out, err) = romflex(&["train", "boxes.toml", "--json"], &dir);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["steps_run"], 30);
    assert_eq!(v["parameters"], serde_json::json!(["a"]));
    assert!(v["final_loss"].as_f64().unwrap() < v["first_loss"].as_f64().unwrap());
    for f in [
        "out/field.json",
        "out/loss.png",
        "out/checkpoints/state.json",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    // A member of the family, meshed from the model and simulated in its field's subspace.
    std::fs::write(
        dir.join("hang.toml"),
        r#"
[mesh]
shape = { model = "out/field.json", beta = [1.1], cells = 8 }
[material]
model = "arap"
youngs = 1e5
poisson = 0.3
density = 1000.0
[[pin]]
center = [0.0, 0.25, 0.15]
radius = 0.1
[solve]
integrator = "reduced"
dt = 0.01
steps = 5
gravity = [0.0, -9.81, 0.0]
[subspace]
kind = "shape_space"
model = "out/field.json"
beta = [1.1]
clusters = 8
"#,
    )
    .unwrap();
    let (code, out, err) = romflex(
        &["simulate", "hang.toml", "--json", "--out", "frames"],
        &dir,
    );
    assert_eq!(code, 0, "{err}");
    let s: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(s["steps"], 5, "{s}");
    // β outside the trained range is refused with the parameter named.
    let bad = std::fs::read_to_string(dir.join("hang.toml"))
        .unwrap()
        .replace("beta = [1.1]\nclusters", "beta = [1.5]\nclusters");
    std::fs::write(dir.join("bad.toml"), bad).unwrap();
    let (code, _, err) = romflex(&["simulate", "bad.toml", "--json", "--out", "frames"], &dir);
    assert_ne!(code, 0);
    assert!(err.contains("outside the trained range"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
