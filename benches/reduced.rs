//! Reduced integrator benchmark (release): the fast_cody fish setting — cd_fish scaled to unit
//! height, ARAP μ = 1e4, ρ = 1e3, h = 0.01, 16 skinning eigenmodes (192 DOFs), 100 clusters, at
//! most 30 local-global iterations, tolerance 1e-8, gravity with the head end pinned — split
//! into precompute phases and per-step time; then full-resolution output x = X + Bz on a
//! ~95k-vertex mesh. fast_cody on this machine (from the issue): 6.3–9.1 ms per step after
//! 10–17 s of precompute. Run: `cargo bench --bench reduced`.

use romflex::scene::reduced::{build_clusters, build_subspace};
use romflex::scene::{Scene, SubspaceKind, prepare};
use romflex::subspace::{SkinningBasis, Subspace};
use std::path::Path;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn fish() {
    let mesh = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/cd_fish/cd_fish.msh");
    if !mesh.exists() {
        eprintln!("SKIP fish: {} not present", mesh.display());
        return;
    }
    let rigged = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/bench_fish_rig.toml");
    let rig_scene = Scene::load(&rigged).unwrap();
    // Height (y extent) 7.572 → 1.
    let text = format!(
        r#"
[mesh]
path = "{}"
scale = {}
[material]
model = "arap"
youngs = 2e4
poisson = 0.0
density = 1000.0
[[pin]]
axis = "z"
above = 0.25
[solve]
integrator = "reduced"
dt = 0.01
max_iters = 30
tol = 1e-8
steps = 300
[subspace]
kind = "skinning"
modes = 16
clusters = 100
"#,
        mesh.display(),
        1.0 / (5.003239201264552 + 2.569047)
    );
    let scene = Scene::from_str(&text, Path::new("fish.toml")).unwrap();
    run_fish("fish, gravity + pinned head", scene);
    run_fish(
        "fish, skeleton rig + swim animation (complementary dynamics)",
        rig_scene,
    );
}

/// Times the precompute phases and the steps of a fish scene (16 skinning modes, 100
/// clusters).
fn run_fish(label: &str, mut scene: Scene) {
    if let Some(d) = std::env::var("ROMFLEX_BENCH_ANDERSON")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        scene.spec.solve.anderson = d;
    }
    let t0 = Instant::now();
    let prep = prepare(&scene).unwrap();
    let load_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let sub = build_subspace(
        &prep,
        &scene.spec,
        SubspaceKind::Skinning,
        16,
        None,
        None,
        0,
    )
    .unwrap();
    let modes_s = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let clusters = build_clusters(&prep, &sub, 100, 0).unwrap();
    let clusters_s = t2.elapsed().as_secs_f64();
    let t3 = Instant::now();
    let mut sim = prep
        .reduced_sim(sub.basis.clone(), &clusters, scene.spec.sim_config())
        .unwrap();
    let matrices_s = t3.elapsed().as_secs_f64();
    let rig_s = prep.rig.as_ref().map_or(0.0, |r| r.seconds);
    let pre = rig_s + modes_s + clusters_s + matrices_s;
    println!(
        "{label}: {} vertices, {} tets, k = {}, {} clusters (after splitting)",
        prep.mesh.num_vertices(),
        prep.mesh.num_tets(),
        sim.dim(),
        sim.num_clusters()
    );
    println!(
        "  precompute {pre:.3} s = rig {rig_s:.3} + modes {modes_s:.3} + clusters {clusters_s:.3} + reduced matrices {matrices_s:.3} \
         (gradient map {:.3}, projections {:.3}, factor {:.3}); mesh load {:.3} s",
        sim.precompute.gradient_map_s,
        sim.precompute.reduced_matrices_s,
        sim.precompute.factorization_s,
        load_s - rig_s
    );
    let mut times = Vec::new();
    let mut iters = Vec::new();
    let mut capped = 0;
    let steps: usize = std::env::var("ROMFLEX_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(scene.spec.solve.steps);
    for _ in 0..steps {
        let t = Instant::now();
        let s = sim.step().unwrap();
        times.push(t.elapsed().as_secs_f64() * 1e3);
        iters.push(s.iterations as f64);
        capped += usize::from(!s.converged);
    }
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    println!(
        "  step: median {:.3} ms, mean {mean:.3} ms, max {:.3} ms; iterations median {} mean {:.1}; {capped} of {steps} steps at the 30-iteration cap",
        median(times.clone()),
        times.iter().cloned().fold(0.0, f64::max),
        median(iters.clone()),
        iters.iter().sum::<f64>() / iters.len() as f64
    );
    let t = Instant::now();
    let x = sim.positions();
    println!(
        "  full-resolution positions ({} vertices): {:.3} ms",
        x.len() / 3,
        t.elapsed().as_secs_f64() * 1e3
    );
}

fn positions_95k() {
    let mesh = romflex::mesh::generate::box_mesh([1.0, 1.0, 1.0], [45, 45, 45]).unwrap();
    let n = mesh.num_vertices();
    let m = 16;
    let w = faer::Mat::<f64>::from_fn(n, m, |i, j| ((i * 7 + j * 13) % 17) as f64 / 17.0);
    let basis = SkinningBasis::new(mesh.vertices.clone(), &w);
    let z: Vec<f64> = (0..basis.dim()).map(|i| (i as f64 * 0.37).sin()).collect();
    let mut u = vec![0.0; 3 * n];
    let mut times = Vec::new();
    for _ in 0..50 {
        let t = Instant::now();
        basis.apply_into(&z, &mut u);
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "positions x = X + Bz, {n} vertices, 16 skinning modes: median {:.3} ms",
        median(times)
    );
}

fn main() {
    fish();
    positions_95k();
}
