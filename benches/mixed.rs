//! Subspace mixed FEM step benchmark (release) on the pegasus drop (`data/pegasus_drop.toml`:
//! 58k tets, 12 skinning eigenmodes, 302 cubature tets, 2 iterations a step, h = 0.01): ms per
//! step of the mixed step with its default (incremental) system and with the exact one, and
//! of standard reduced FEM in the same subspace and cubature, the three interleaved in one
//! process over several rounds, so that their ratios survive this machine's noise. The Python
//! reference (simkit) takes 72.5 ms per MFEM step here; the target is 1.5 ms. Run:
//! `cargo bench --bench mixed`.

use romflex::run::{Simulator, build_simulator};
use romflex::scene::{Integrator, Scene, prepare};
use romflex::sim::mixed::MixedHessian;
use std::path::Path;
use std::time::Instant;

const STEPS: usize = 300;
const ROUNDS: usize = 5;

/// (mean, median) ms per step over one run.
fn run(scene: &Scene, integrator: Integrator, hessian: MixedHessian) -> (f64, f64) {
    let mut sc = scene.clone();
    sc.spec.solve.integrator = integrator;
    sc.spec.solve.mfem_hessian = hessian;
    let body = prepare(&sc).unwrap();
    let Simulator::Mixed(mut sim) = build_simulator(&sc, &body).unwrap().0 else {
        unreachable!("mfem and reduced-fem build the mixed simulator");
    };
    let mut times = Vec::with_capacity(STEPS);
    for _ in 0..STEPS {
        let t = Instant::now();
        sim.step().unwrap();
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let mean = times.iter().sum::<f64>() / STEPS as f64;
    times.sort_by(f64::total_cmp);
    (mean, times[STEPS / 2])
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mesh = root.join("../shared/data/pegasus/pegasus.mesh");
    if !mesh.exists() {
        eprintln!("SKIP mixed: {} not present", mesh.display());
        return;
    }
    let scene = Scene::load(&root.join("data/pegasus_drop.toml")).unwrap();
    println!(
        "pegasus drop, {STEPS} steps, {} iterations a step, {ROUNDS} rounds interleaved",
        scene.spec.solve.max_iters
    );
    let (mut mfem, mut exact, mut fem) = (Vec::new(), Vec::new(), Vec::new());
    for round in 0..ROUNDS {
        let a = run(&scene, Integrator::Mfem, MixedHessian::Auto);
        let b = run(&scene, Integrator::Mfem, MixedHessian::Exact);
        let c = run(&scene, Integrator::ReducedFem, MixedHessian::Auto);
        println!(
            "round {round}: mfem {:.3} ms/step (median {:.3}), mfem with the exact system {:.3} \
             (median {:.3}), reduced-fem {:.3} (median {:.3})",
            a.0, a.1, b.0, b.1, c.0, c.1
        );
        mfem.push(a.0);
        exact.push(b.0);
        fem.push(c.0);
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let ratio = |a: &[f64], b: &[f64]| median(a.iter().zip(b).map(|(x, y)| x / y).collect());
    println!(
        "median over rounds: mfem {:.3} ms/step, exact system {:.3}, reduced-fem {:.3}; \
         mfem / exact {:.3}, mfem / reduced-fem {:.3}",
        median(mfem.clone()),
        median(exact.clone()),
        median(fem.clone()),
        ratio(&mfem, &exact),
        ratio(&mfem, &fem)
    );
}
