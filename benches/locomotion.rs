//! Modal actuation benchmark (release): the shipped quadruped (data/locomotion_quadruped.toml: 11k tets,
//! 16 skinning modes = 192 DOFs, 100 clusters, 6 actuated modes, 64 contact points, 10
//! local-global iterations, h = 0.01). Per step: passive (no actuation, no floor), actuated
//! without floor, actuated on the floor — the cost breakdown; then one CMA-ES generation of 16
//! rollouts × 500 steps on 1 and on 2 threads (parallel efficiency), and a gait search.
//! Reference (Python, 2D horse, 1,848 vertices, m = 6, 5 clusters, 30 contact points): 2.1 ms
//! per step, 17.9 s per 16-rollout generation. Run: `cargo bench --bench locomotion`
//! (`-- --generations G` for the search, default 40; `-- --slab` times the 2D-like planar slab
//! instead; `-- --reference` runs the full-space check instead: a gait searched on a coarse
//! copy, reduced at several sizes against the full-space reference with the same active
//! energy and contact rule).

use romflex::gait::scene::scene_walker;
use romflex::gait::{OptimizeOptions, optimize};
use romflex::run::{Simulator, build_simulator};
use romflex::scene::{Scene, prepare};
use std::path::Path;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median ms per step over `steps` steps of the scene's reduced simulation, one thread.
fn ms_per_step(scene: &Scene, steps: usize) -> (f64, f64) {
    let body = prepare(scene).unwrap();
    let (sim, _) = build_simulator(scene, &body).unwrap();
    let Simulator::Reduced(mut sim) = sim else {
        panic!("reduced")
    };
    sim.set_parallel(false);
    let mut times = Vec::with_capacity(steps);
    let mut iters = 0;
    for _ in 0..steps {
        let t = Instant::now();
        iters += sim.step().unwrap().iterations;
        times.push(t.elapsed().as_secs_f64());
    }
    (1e3 * median(times), iters as f64 / steps as f64)
}

/// One CMA-ES generation of 16 rollouts on 1 and on 2 threads (medians of 3).
fn generation_timing(sw: &romflex::gait::scene::SceneWalker) {
    let generation = |threads: usize| {
        let opts = OptimizeOptions {
            generations: 1,
            population: 16,
            seed: 1,
            sigma: 0.25,
        };
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let t = Instant::now();
                optimize(&sw.walker, &sw.space, &opts, |_, _| Ok(())).unwrap();
                t.elapsed().as_secs_f64()
            })
    };
    // Warm both pools' simulations first (the walker keeps one per thread).
    generation(2);
    let one: Vec<f64> = (0..3).map(|_| generation(1)).collect();
    let two: Vec<f64> = (0..3).map(|_| generation(2)).collect();
    let (one, two) = (median(one), median(two));
    println!(
        "one generation (16 rollouts × {} steps): {one:.2} s on 1 thread, {two:.2} s on 2 \
         (speed-up {:.2}, parallel efficiency {:.0} %)",
        sw.walker.steps,
        one / two,
        50.0 * one / two
    );
}

/// The 2D-like slab (data/locomotion_slab.toml), sized like the reference's 2D horse.
fn slab() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/locomotion_slab.toml");
    let scene = Scene::load(&path).unwrap();
    let body = prepare(&scene).unwrap();
    let (ms, it) = ms_per_step(&scene, 500);
    println!(
        "planar slab ({} vertices, {} tets, 6 skinning modes, 5 clusters, 30 contact points): \
         {ms:.3} ms/step ({it:.1} it)",
        body.mesh.num_vertices(),
        body.mesh.num_tets()
    );
    generation_timing(&scene_walker(&scene).unwrap());
}

/// Centre of mass of flat positions x with lumped DOF masses m.
fn com(x: &[f64], m: &[f64]) -> [f64; 3] {
    let total: f64 = m.iter().step_by(3).sum();
    let mut c = [0.0; 3];
    for (v, p) in x.chunks(3).enumerate() {
        for d in 0..3 {
            c[d] += m[3 * v] * p[d] / total;
        }
    }
    c
}

/// A gait searched on a coarse quadruped (`cells`; 20 generations in the scene's reduced
/// model), then 100 steps of it in full space against reduced runs at several sizes — forward
/// travel and the largest horizontal gap of the paths. (A tumbling gait, like the scene's
/// default travelling wave, is chaotic: its paths part whatever the model.)
fn reference_check(scene: &Scene, cells: [usize; 3]) {
    let mut coarse = scene.clone();
    coarse.spec.mesh.box_.as_mut().expect("a box scene").cells = cells;
    coarse.spec.solve.steps = 100;
    coarse.spec.gait.as_mut().unwrap().steps = Some(100);
    let sw = scene_walker(&coarse).unwrap();
    let opts = OptimizeOptions {
        generations: 20,
        population: 16,
        seed: 1,
        sigma: 0.25,
    };
    let gait = optimize(&sw.walker, &sw.space, &opts, |_, _| Ok(()))
        .unwrap()
        .best_signal;
    coarse.spec.actuation.as_mut().unwrap().signals = gait.modes.clone();
    coarse.spec.actuation.as_mut().unwrap().gait = None;
    let body = prepare(&coarse).unwrap();
    let m = body.dof_mass().unwrap();
    let steps = 100;
    let t = Instant::now();
    let mut full = body
        .full_space_sim(romflex::sim::SimConfig {
            newton_tol: 1e-8,
            max_newton_iters: 200,
            ..coarse.spec.sim_config()
        })
        .unwrap();
    let mut path_full = Vec::with_capacity(steps);
    let mut unconverged = 0;
    for _ in 0..steps {
        unconverged += usize::from(!full.step().unwrap().converged);
        path_full.push(com(&full.x, &m));
    }
    let full_ms = 1e3 * t.elapsed().as_secs_f64() / steps as f64;
    let c0 = com(
        &body
            .mesh
            .vertices
            .iter()
            .flatten()
            .copied()
            .collect::<Vec<_>>(),
        &m,
    );
    let fwd = |c: &[f64; 3]| c[0] - c0[0];
    println!(
        "against full space ({} tets, a searched gait, {steps} steps): full space {:+.4} m forward, \
         {full_ms:.0} ms/step, {unconverged} unconverged",
        body.mesh.num_tets(),
        fwd(path_full.last().unwrap())
    );
    // The reduced integrator with every DOF a column and every tet a cluster: what remains of
    // the gap is the two solvers' contact, not the subspace.
    {
        let n = body.mesh.num_vertices();
        let basis = std::sync::Arc::new(romflex::subspace::DenseBasis {
            columns: faer::Mat::<f64>::identity(3 * n, 3 * n),
        });
        let config = romflex::sim::SimConfig {
            newton_tol: 1e-6,
            max_newton_iters: 300,
            ..coarse.spec.sim_config()
        };
        let mut sim = body
            .reduced_sim(
                basis,
                &romflex::cubature::Clusters::per_tet(body.mesh.num_tets()),
                config,
            )
            .unwrap();
        let t = Instant::now();
        let (mut gap, mut last, mut unconv) = (0.0f64, c0, 0);
        for c in &path_full {
            unconv += usize::from(!sim.step().unwrap().converged);
            last = com(&sim.positions(), &m);
            gap = gap.max(((last[0] - c[0]).powi(2) + (last[1] - c[1]).powi(2)).sqrt());
        }
        println!(
            "  reduced, full basis, per-tet clusters: {:+.4} m forward ({:+.1} % of full space), \
             paths at most {:.4} m apart, {:.1} ms/step, {unconv} unconverged",
            fwd(&last),
            100.0 * (fwd(&last) / fwd(path_full.last().unwrap()) - 1.0),
            gap,
            1e3 * t.elapsed().as_secs_f64() / steps as f64
        );
    }
    // The last two: every tet a cluster, so their gap is the subspace's alone.
    let nt = body.mesh.num_tets();
    for (modes, clusters) in [(8, 30), (16, 100), (32, 300), (16, nt), (32, nt)] {
        let mut s = coarse.clone();
        let sub = s.spec.subspace.as_mut().unwrap();
        sub.modes = romflex::scene::ModeCount::Count(modes);
        sub.clusters = clusters;
        let (sim, _) = build_simulator(&s, &body).unwrap();
        let Simulator::Reduced(mut sim) = sim else {
            panic!("reduced")
        };
        let t = Instant::now();
        let mut gap = 0.0f64;
        let mut last = c0;
        for c in &path_full {
            sim.step().unwrap();
            last = com(&sim.positions(), &m);
            gap = gap.max(((last[0] - c[0]).powi(2) + (last[1] - c[1]).powi(2)).sqrt());
        }
        println!(
            "  reduced {modes:>2} modes, {clusters:>3} clusters: {:+.4} m forward ({:+.1} % of \
             full space), paths at most {:.4} m apart, {:.3} ms/step",
            fwd(&last),
            100.0 * (fwd(&last) / fwd(path_full.last().unwrap()) - 1.0),
            gap,
            1e3 * t.elapsed().as_secs_f64() / steps as f64
        );
    }
}

fn main() {
    if std::env::args().any(|a| a == "--reference") {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/locomotion_quadruped.toml");
        reference_check(&Scene::load(&path).unwrap(), [12, 6, 5]);
        return;
    }
    if std::env::args().any(|a| a == "--slab") {
        slab();
        return;
    }
    let generations = std::env::args()
        .skip_while(|a| a != "--generations")
        .nth(1)
        .map(|g| g.parse().expect("--generations N"))
        .unwrap_or(40);
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/locomotion_quadruped.toml");
    let scene = Scene::load(&path).unwrap();
    let body = prepare(&scene).unwrap();
    println!(
        "quadruped: {} vertices, {} tets",
        body.mesh.num_vertices(),
        body.mesh.num_tets()
    );
    let variant = |actuated: bool, floor: bool| {
        let mut s = scene.clone();
        if !actuated {
            s.spec.actuation = None;
            s.spec.gait = None;
        }
        if !floor {
            s.spec.contact = None;
        }
        s
    };
    let (passive, it_p) = ms_per_step(&variant(false, false), 500);
    let (resting, it_r) = ms_per_step(&variant(false, true), 500);
    let (active, it_a) = ms_per_step(&variant(true, false), 500);
    let (walking, it_w) = ms_per_step(&variant(true, true), 500);
    println!("ms/step (median of 500, one thread; mean local-global iterations):");
    println!("  passive, no floor        {passive:.3} ms  ({it_p:.1} it)");
    println!("  passive on the floor     {resting:.3} ms  ({it_r:.1} it)");
    println!("  actuated, no floor       {active:.3} ms  ({it_a:.1} it)");
    println!("  actuated on the floor    {walking:.3} ms  ({it_w:.1} it)");

    let t = Instant::now();
    let sw = scene_walker(&scene).unwrap();
    println!("walker precompute {:.2} s", t.elapsed().as_secs_f64());
    generation_timing(&sw);

    let opts = OptimizeOptions {
        generations,
        population: 16,
        seed: 1,
        sigma: 0.25,
    };
    let t = Instant::now();
    let report = optimize(&sw.walker, &sw.space, &opts, |_, _| Ok(())).unwrap();
    let secs = t.elapsed().as_secs_f64();
    let best = sw.walker.rollout(&report.best_signal).unwrap();
    let initial = sw.walker.rollout(&sw.signal).unwrap();
    println!(
        "CMA-ES, {} generations × 16 (seed 1): {secs:.1} s; best gait: {:+.3} m forward = {:.2} \
         body lengths ({:.2} m) in {:.1} s, alignment {:.3}, {} unconverged steps; the scene's \
         travelling wave: {:+.3} m, alignment {:.3}",
        report.generations.len(),
        best.displacement,
        best.displacement / sw.body_length,
        sw.body_length,
        sw.walker.steps as f64 * scene.spec.solve.dt,
        best.alignment,
        best.unconverged_steps,
        initial.displacement,
        initial.alignment,
    );
}
