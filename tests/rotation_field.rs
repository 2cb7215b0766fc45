//! Linear cluster rotations (`[solve] cluster_rotations = "linear"`,
//! `romflex::sim::rotation_field`): against exact per-tet integration (the error budget's
//! Galerkin run) they cut the clustered cubature's error on bending bodies, rigged and pinned;
//! with one tet per cluster they are the constant rotation exactly; the state carries their
//! rotation gradients; their energy is the minimum over a set that holds the constant rotation.

mod common;
use common::load;
use romflex::bench::{SweepOptions, SweepReport, sweep};
use romflex::cubature::Clusters;
use romflex::scene::Scene;
use romflex::sim::ClusterRotations;
use std::path::Path;

fn manifest(rel: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// The bench sweep of `scene` (its own kind) with the error budget, under `rotations`.
fn budget_sweep(
    scene: &Scene,
    rotations: ClusterRotations,
    modes: usize,
    clusters: &[usize],
) -> SweepReport {
    let mut scene = scene.clone();
    scene.spec.solve.cluster_rotations = rotations;
    let options = SweepOptions {
        reference: None,
        budget: true,
        crom_model: None,
        ..Default::default()
    };
    sweep(&scene, &[], &[modes], clusters, &options, |_| {}).unwrap()
}

/// Per cluster count: (constant run, linear run) of the same subspace and clusters.
fn compare(scene: &Scene, modes: usize, clusters: &[usize]) -> Vec<(f64, f64, f64, f64)> {
    let constant = budget_sweep(scene, ClusterRotations::Constant, modes, clusters);
    let linear = budget_sweep(scene, ClusterRotations::Linear, modes, clusters);
    assert_eq!(constant.reference_unconverged_steps, 0);
    constant
        .runs
        .iter()
        .zip(&linear.runs)
        .map(|(c, l)| {
            println!("constant {c:?}\nlinear {l:?}");
            assert_eq!(c.clusters_used, l.clusters_used, "the same clusters");
            assert_eq!(c.unconverged_steps + l.unconverged_steps, 0);
            let (bc, bl) = (c.budget.as_ref().unwrap(), l.budget.as_ref().unwrap());
            // The subspace is the same, and with one tet per cluster so is the energy: the
            // Galerkin runs agree to their tight solve (the linear one has no Newton finish).
            let (gc, gl) = (bc.galerkin_rel_error, bl.galerkin_rel_error);
            assert!((gc - gl).abs() <= 1e-6 * gc, "Galerkin {gc} vs {gl}");
            (
                bc.cubature_rel_error,
                bl.cubature_rel_error,
                c.trajectory_rel_error,
                l.trajectory_rel_error,
            )
        })
        .collect()
}

#[test]
fn linear_rotations_cut_the_cubature_error_of_a_bending_rig() {
    // The rigged bar of `romflex demo --rig`: its far bone swings 0.5 rad about the near end's
    // pivot, bending the bar; 12 skinning modes, 100 steps (the swing and the jiggle after).
    let mut scene = Scene::load(&manifest("data/demo_rig.toml")).unwrap();
    scene.spec.solve.steps = 100;
    let rows = compare(&scene, 12, &[10, 25]);
    for &(cc, cl, ec, el) in &rows {
        // Measured (2026-12-24): cubature 0.29 / 0.23 constant, 0.13 / 0.10 linear.
        assert!(cl < 0.6 * cc, "cubature: linear {cl} vs constant {cc}");
        assert!(cl < 0.2, "linear cubature {cl}");
        assert!(el < ec, "trajectory: linear {el} vs constant {ec}");
    }
}

/// A stiff cantilever (E = 5e5) sagging under gravity and swinging back.
const CANTILEVER: &str = r#"
[mesh]
box = { size = [1.0, 0.2, 0.2], cells = [20, 4, 4] }
[material]
model = "arap"
youngs = 5e5
poisson = 0.0
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
integrator = "reduced"
dt = 0.01
steps = 60
max_iters = 40
tol = 1e-8
[subspace]
kind = "skinning"
modes = 6
clusters = 10
"#;

#[test]
fn linear_rotations_let_few_clusters_hold_a_bending_cantilever() {
    // 6 skinning modes follow the full space to 0.4 % with exact integration; 10 clusters of
    // one rotation each stiffen it (measured 0.128), 10 with a linear rotation field do not
    // (0.017).
    let (scene, _) = load(CANTILEVER);
    let rows = compare(&scene, 6, &[10]);
    let (cc, cl, ec, el) = rows[0];
    assert!(cl < 0.3 * cc, "cubature: linear {cl} vs constant {cc}");
    assert!(
        cl < 0.04 && el < 0.05,
        "linear: cubature {cl}, trajectory {el}"
    );
    assert!(ec > 0.05, "constant rotations stiffen the bending: {ec}");
}

/// The scene's skinning subspace with `modes` modes.
fn skinning(
    prep: &romflex::body::Body,
    scene: &Scene,
    modes: usize,
) -> romflex::scene::reduced::BuiltSubspace {
    romflex::scene::reduced::build_subspace(
        prep,
        &scene.spec,
        romflex::scene::SubspaceKind::Skinning,
        modes,
        None,
        None,
        0,
    )
    .unwrap()
}

/// Positions after `steps` steps of the scene's skinning subspace on `clusters`.
fn positions(
    text: &str,
    clusters: impl Fn(usize) -> Clusters,
    config: romflex::sim::SimConfig,
    steps: usize,
) -> (Vec<f64>, romflex::sim::ReducedSim) {
    let (scene, prep) = load(text);
    let built = skinning(&prep, &scene, 4);
    let cl = clusters(prep.mesh.num_tets());
    let mut sim = prep.reduced_sim(built.basis, &cl, config).unwrap();
    for _ in 0..steps {
        assert!(sim.step().unwrap().converged);
    }
    (sim.positions(), sim)
}

fn rig_text() -> String {
    std::fs::read_to_string(manifest("data/demo_rig.toml"))
        .unwrap()
        .replace("cells = [20, 4, 4]", "cells = [10, 2, 2]")
}

fn config(rotations: ClusterRotations) -> romflex::sim::SimConfig {
    let (scene, _) = load(&rig_text());
    let mut c = scene.spec.sim_config();
    c.cluster_rotations = rotations;
    // The Newton finish models one rotation per cluster; off for both, so the runs compare.
    c.newton_finish = false;
    c.max_newton_iters = 100;
    c
}

#[test]
fn one_tet_per_cluster_makes_linear_rotations_the_constant_ones() {
    // A single tet has no extent to spread a rotation over (its moments vanish), so the linear
    // field is its constant rotation and the run is the same to roundoff.
    let per_tet = Clusters::per_tet;
    let (a, _) = positions(&rig_text(), per_tet, config(ClusterRotations::Constant), 30);
    let (b, _) = positions(&rig_text(), per_tet, config(ClusterRotations::Linear), 30);
    let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let worst = a
        .iter()
        .zip(&b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    assert!(worst <= 1e-12 * scale, "per-tet clusters differ by {worst}");
}

/// Eight slabs of the bar along x (each a cluster that bends with it).
fn slabs(text: &str) -> impl Fn(usize) -> Clusters {
    let (_, prep) = load(text);
    let of_tet: Vec<u32> = (0..prep.mesh.num_tets())
        .map(|t| ((prep.mesh.tet_centroid(t)[0] * 8.0).floor() as u32).min(7))
        .collect();
    move |_| Clusters {
        of_tet: of_tet.clone(),
        count: 8,
    }
}

#[test]
fn the_state_carries_the_rotation_gradients_and_continues_bit_for_bit() {
    let text = rig_text();
    let (_, mut sim) = positions(&text, slabs(&text), config(ClusterRotations::Linear), 25);
    let state = sim.state();
    assert_eq!(state.rotation_gradients.len(), 8);
    let spread = state
        .rotation_gradients
        .iter()
        .flatten()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(spread > 1e-3, "the swinging bar bends its slabs: {spread}");
    let run = |sim: &mut romflex::sim::ReducedSim| {
        for _ in 0..10 {
            sim.step().unwrap();
        }
        sim.positions()
    };
    let first = run(&mut sim);
    sim.set_state(&state).unwrap();
    assert_eq!(run(&mut sim), first, "restored state continues bit for bit");
    // Without the gradients it still runs (they start at zero), but a wrong count is refused.
    let mut bad = state.clone();
    bad.rotation_gradients.pop();
    let err = sim.set_state(&bad).unwrap_err().to_string();
    assert!(err.contains("state.rotation_gradients"), "{err}");
    bad.rotation_gradients.clear();
    sim.set_state(&bad).unwrap();
    // A constant-rotation simulation takes no gradients.
    let (_, mut constant) = positions(&text, slabs(&text), config(ClusterRotations::Constant), 1);
    let err = constant.set_state(&state).unwrap_err().to_string();
    assert!(err.contains("state.rotation_gradients"), "{err}");
}

#[test]
fn linear_energy_is_the_minimum_over_a_set_holding_the_constant_rotation() {
    // E_c = min over R and Θ, Θ = 0 being the constant model: at any state the linear energy
    // is at most the constant one, and a sum of squares. On the bending bar it is the nearer to
    // the exact per-tet energy (the constant model charges the rotation spread as strain).
    let text = rig_text();
    let (_, mut linear) = positions(&text, slabs(&text), config(ClusterRotations::Linear), 0);
    let (_, mut constant) = positions(&text, slabs(&text), config(ClusterRotations::Constant), 0);
    let per_tet = Clusters::per_tet;
    let (_, mut exact) = positions(&text, per_tet, config(ClusterRotations::Constant), 0);
    assert!(linear.elastic_energy().unwrap().abs() < 1e-12);
    let mut nearer = 0;
    for step in 0..40 {
        linear.step().unwrap();
        // The other models evaluated at the linear run's state.
        let mut state = linear.state();
        state.rotation_gradients.clear();
        constant.set_state(&state).unwrap();
        state.rotations = vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; exact.num_clusters()];
        exact.set_state(&state).unwrap();
        let (el, ec, ee) = (
            linear.elastic_energy().unwrap(),
            constant.elastic_energy().unwrap(),
            exact.elastic_energy().unwrap(),
        );
        assert!(el >= -1e-12 * ec.abs().max(1e-12), "step {step}: {el}");
        assert!(
            el <= ec * (1.0 + 1e-12),
            "step {step}: linear {el} > constant {ec}"
        );
        nearer += usize::from((el - ee).abs() < 0.5 * (ec - ee).abs());
    }
    // Measured: on all 40 steps.
    assert!(
        nearer >= 36,
        "linear energy the nearer to exact on {nearer} of 40 steps"
    );
}

#[test]
fn the_newton_finish_converges_stiff_steps_with_linear_rotations() {
    // With 20 clusters the stiff cantilever's local-global converges slowly: without the
    // finish 14 of 60 steps stopped at the cap (measured); with it every step converges, to
    // the same motion.
    let (scene, prep) = load(CANTILEVER);
    let built = skinning(&prep, &scene, 6);
    let clusters = prep.clusters(&built, 20, 7).unwrap();
    let run = |finish: bool| {
        let mut config = scene.spec.sim_config();
        config.cluster_rotations = ClusterRotations::Linear;
        config.newton_finish = finish;
        config.max_newton_iters = 30;
        let mut sim = prep
            .reduced_sim(built.basis.clone(), &clusters, config)
            .unwrap();
        let (mut unconverged, mut newton) = (0, 0);
        for _ in 0..60 {
            let stats = sim.step().unwrap();
            unconverged += usize::from(!stats.converged);
            newton += stats.newton_iterations;
        }
        (sim.positions(), unconverged, newton)
    };
    let (plain, plain_unconverged, _) = run(false);
    let (finished, unconverged, newton) = run(true);
    println!(
        "unconverged: {plain_unconverged} without the finish, {unconverged} with it ({newton} Newton iterations)"
    );
    assert!(
        plain_unconverged > 5,
        "local-global alone: {plain_unconverged}"
    );
    assert_eq!(unconverged, 0);
    assert!(newton > 0);
    let rest = prep.mesh.vertices.iter().flatten();
    let sag = finished
        .iter()
        .zip(rest)
        .fold(0.0f64, |m, (x, x0)| m.max((x - x0).abs()));
    let gap = finished
        .iter()
        .zip(&plain)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(
        gap < 1e-3 * sag,
        "finish moved the motion by {gap} of {sag}"
    );
}
