//! POD of other motions plus the lowest rig-orthogonal displacement eigenmodes
//! (`[subspace] vibration_modes`, `Body::pod_subspace`): on a rigged quadruped, out of sample,
//! the same number of dimensions follows the full-space simulator more closely than POD alone.

use romflex::bench::{SweepOptions, SweepRun, sweep};
use romflex::scene::{Scene, SubspaceKind};
use std::path::{Path, PathBuf};

/// The shipped quadruped scenes (`scripts/quadruped_scenes.py`) on a coarser mesh (one cell
/// across a leg instead of two, 5× fewer tets) and 120 steps (the trot's two cycles), written to
/// a fresh directory: the trot and the two exercise runs POD trains on.
fn coarse_quadruped(tag: &str) -> (PathBuf, Vec<PathBuf>) {
    let dir = std::env::temp_dir().join(format!("romflex-vibration-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/quadruped");
    let mut written = Vec::new();
    for name in ["trot", "exercise_1", "exercise_2"] {
        let text = std::fs::read_to_string(source.join(format!("{name}.toml"))).unwrap();
        assert!(text.contains("cells = [20, 10, 12]") && text.contains("steps = 180"));
        let coarse = text
            .replace("cells = [20, 10, 12]", "cells = [10, 5, 6]")
            .replace("steps = 180", "steps = 120");
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, coarse).unwrap();
        written.push(path);
    }
    let trot = written.remove(0);
    (trot, written)
}

/// The bench sweep's POD run with the error budget: `modes` POD vectors and `vibration`
/// eigenmodes, 50 clusters.
fn pod_run(scene: &Scene, modes: usize, vibration: usize) -> SweepRun {
    let mut scene = scene.clone();
    scene.spec.subspace.as_mut().unwrap().vibration_modes = vibration;
    let options = SweepOptions {
        budget: true,
        ..Default::default()
    };
    let report = sweep(
        &scene,
        &[SubspaceKind::Pod],
        &[modes],
        &[50],
        &options,
        |_| {},
    )
    .unwrap();
    assert_eq!(report.reference_unconverged_steps, 0);
    let run = report.runs.into_iter().next().unwrap();
    println!("{run:?}");
    assert_eq!(run.unconverged_steps, 0);
    run
}

#[test]
fn vibration_modes_cut_the_galerkin_error_of_pod_on_a_rigged_quadruped() {
    let (trot, exercises) = coarse_quadruped("galerkin");
    let mut scene = Scene::load(&trot).unwrap();
    scene.spec.subspace.as_mut().unwrap().snapshot_scenes = exercises;
    let plain = pod_run(&scene, 24, 0);
    let mixed = pod_run(&scene, 16, 8);
    assert_eq!((plain.dim, mixed.dim), (24, 24), "the same dimension");
    assert_eq!((plain.vibration_modes, mixed.vibration_modes), (0, 8));
    // The Galerkin error (every tet integrated, every step solved tightly) against the
    // full-space simulator, out of sample (POD trained on the exercises, scored on the trot).
    // Measured (2026-12-24): 0.85 for POD 24, 0.65 for POD 16 + 8 vibration modes; their best
    // fits are 0.13 and 0.06.
    let g = |r: &SweepRun| r.budget.as_ref().unwrap().galerkin_rel_error;
    let (gp, gm) = (g(&plain), g(&mixed));
    assert!(gm < 0.85 * gp, "Galerkin: POD + modes {gm} vs POD {gp}");
    assert!(gm < 0.75, "Galerkin error of POD + modes {gm}");
    assert!(
        mixed.projection_rel_error < plain.projection_rel_error,
        "best fit: POD + modes {} vs POD {}",
        mixed.projection_rel_error,
        plain.projection_rel_error
    );
}

#[test]
fn too_many_vibration_modes_are_a_clear_error() {
    let (trot, _) = coarse_quadruped("refused");
    let body = romflex::scene::prepare(&Scene::load(&trot).unwrap()).unwrap();
    let n3 = 3 * body.mesh.num_vertices();
    let snapshots = faer::Mat::from_fn(n3, 4, |i, j| ((7 * i + 3 * j) % 11) as f64 - 5.0);
    let err = body
        .pod_subspace(&snapshots, 2, n3, None)
        .err()
        .expect("more eigenmodes than degrees of freedom are refused");
    assert!(err.to_string().contains("degrees of freedom"), "{err}");
}
