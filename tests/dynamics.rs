//! Properties of the full-space implicit Euler integrator that hold exactly or bound it:
//! energy never grows without forcing, momentum is conserved, rigid translation is exact,
//! heavy damping relaxes to the static solution, thread count does not change results, and
//! stress cases (large dt, fast spin, 1e5 stiffness contrast, long runs) stay finite.

mod common;
use romflex::scene::{Scene, prepare};
use romflex::sim::FullSpaceSim;
use std::path::Path;

fn sim_from(text: &str) -> (FullSpaceSim, romflex::body::Body) {
    let scene = Scene::from_str(text, Path::new("test.toml")).unwrap();
    let prep = prepare(&scene).unwrap();
    let sim = prep.full_space_sim(scene.spec.sim_config()).unwrap();
    (sim, prep)
}

fn scene(model: &str, extra: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.2, 0.2], cells = [10, 2, 2] }}
[material]
model = "{model}"
youngs = 1e5
poisson = 0.4
density = 1000.0
{extra}
"#
    )
}

#[test]
fn energy_never_grows_without_forcing() {
    for model in ["linear", "arap", "corotational", "stable-neo-hookean"] {
        let text = scene(
            model,
            "[initial]\nvelocity = [0.0, 0.0, 1.0]\nangular_velocity = [0.0, 0.0, 3.0]\n[solve]\ndt = 0.01\ngravity = [0.0, 0.0, 0.0]\n",
        );
        let (mut sim, _) = sim_from(&text);
        let mut e = sim.total_energy().unwrap();
        let e0 = e;
        for step in 0..150 {
            let stats = sim.step().unwrap();
            assert!(stats.converged, "{model} step {step}: {stats:?}");
            let en = sim.total_energy().unwrap();
            assert!(
                en <= e + 1e-9 * e0,
                "{model}: energy grew at step {step}: {e} -> {en}"
            );
            e = en;
        }
        if model == "linear" {
            // Linear elasticity sees the linearized rotation X + t ω×X as strain-free: the body
            // drifts without force and its energy is conserved.
            assert!((e - e0).abs() <= 1e-10 * e0, "linear: {e0} -> {e}");
        } else {
            assert!(
                e < (1.0 - 1e-6) * e0,
                "{model}: implicit Euler should dissipate ({e0} -> {e})"
            );
        }
    }
}

#[test]
fn gravity_with_pins_dissipates_total_energy() {
    let text = scene(
        "stable-neo-hookean",
        "[[pin]]\naxis = \"x\"\nbelow = 0.0\n[solve]\ndt = 0.02\n",
    );
    let (mut sim, _) = sim_from(&text);
    let mut e = sim.total_energy().unwrap();
    for _ in 0..100 {
        sim.step().unwrap();
        let en = sim.total_energy().unwrap();
        assert!(en <= e + 1e-9 * e.abs().max(1.0));
        e = en;
    }
    assert!(
        e < 0.0,
        "the beam should have sagged, releasing potential energy"
    );
}

#[test]
fn free_body_conserves_linear_momentum_and_translates_rigidly() {
    let text = scene(
        "corotational",
        "[initial]\nvelocity = [0.3, -0.2, 0.1]\nangular_velocity = [1.0, 2.0, 0.5]\n[solve]\ngravity = [0.0, 0.0, 0.0]\n",
    );
    let (mut sim, _) = sim_from(&text);
    let momentum = |s: &FullSpaceSim| {
        let mut p = [0.0; 3];
        for (v, m) in s.vertex_mass.iter().enumerate() {
            for d in 0..3 {
                p[d] += m * s.v[3 * v + d];
            }
        }
        p
    };
    let p0 = momentum(&sim);
    for _ in 0..50 {
        sim.step().unwrap();
    }
    let p1 = momentum(&sim);
    let total: f64 = sim.vertex_mass.iter().sum();
    for d in 0..3 {
        assert!(
            (p1[d] - p0[d]).abs() <= 1e-9 * total,
            "momentum drift {p0:?} -> {p1:?}"
        );
    }

    // Pure translation has no strain: x(t) = X + v t exactly.
    let text = scene(
        "stable-neo-hookean",
        "[initial]\nvelocity = [0.3, -0.2, 0.1]\n[solve]\ngravity = [0.0, 0.0, 0.0]\n",
    );
    let (mut sim, prep) = sim_from(&text);
    for _ in 0..20 {
        sim.step().unwrap();
    }
    let t = sim.time;
    for (v, p) in prep.mesh.vertices.iter().enumerate() {
        let want = [p[0] + 0.3 * t, p[1] - 0.2 * t, p[2] + 0.1 * t];
        for d in 0..3 {
            assert!((sim.x[3 * v + d] - want[d]).abs() < 1e-12, "vertex {v}");
        }
    }
}

#[test]
fn heavy_damping_relaxes_to_static_equilibrium() {
    let base = "[[pin]]\naxis = \"x\"\nbelow = 0.0\n";
    let (mut stat, _) = sim_from(&format!(
        "{}[solve]\nkind = \"static\"\n",
        scene("stable-neo-hookean", base)
    ));
    stat.solve_static().unwrap();
    let (mut dynm, _) = sim_from(&format!(
        "{}[solve]\ndt = 0.05\nrayleigh_alpha = 20.0\n",
        scene("stable-neo-hookean", base)
    ));
    for _ in 0..400 {
        dynm.step().unwrap();
    }
    let us = stat.displacement();
    let ud = dynm.displacement();
    let num: f64 = us
        .iter()
        .zip(&ud)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        .sqrt();
    let den: f64 = us.iter().map(|a| a * a).sum::<f64>().sqrt();
    assert!(den > 1e-3, "the static solution should deflect");
    assert!(
        num / den < 1e-6,
        "damped dynamics ended {:.2e} (relative) from statics",
        num / den
    );
}

#[test]
fn consistent_and_lumped_mass_agree_to_discretization_error() {
    let run = |mass: &str| {
        let (mut sim, _) = sim_from(&format!(
            "{}[solve]\ndt = 0.01\nmass = \"{mass}\"\n",
            scene("linear", "[[pin]]\naxis = \"x\"\nbelow = 0.0\n")
        ));
        for _ in 0..30 {
            sim.step().unwrap();
        }
        sim.displacement()
    };
    let (a, b) = (run("lumped"), run("consistent"));
    let num: f64 = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    let den: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(
        num / den < 0.05 && num > 0.0,
        "relative difference {}",
        num / den
    );
}

#[test]
fn results_are_identical_for_one_and_two_threads() {
    let text = scene(
        "stable-neo-hookean",
        "[[pin]]\naxis = \"x\"\nbelow = 0.0\n[initial]\nangular_velocity = [1.0, 0.0, 2.0]\n",
    );
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let (mut sim, _) = sim_from(&text);
            for _ in 0..15 {
                sim.step().unwrap();
            }
            sim.x
        })
    };
    let (a, b) = (run(1), run(2));
    assert!(
        a.iter().zip(&b).all(|(p, q)| p.to_bits() == q.to_bits()),
        "trajectories differ between 1 and 2 threads"
    );
}

#[test]
fn stress_large_dt_fast_spin_high_contrast_long_run() {
    let text = format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.2, 0.2], cells = [8, 2, 2] }}
[material]
model = "stable-neo-hookean"
youngs = 1e4
poisson = 0.45
density = 1000.0
[[material.region]]
box = {{ min = [0.0, 0.0, 0.0], max = [0.5, 0.2, 0.2] }}
youngs = 1e9
[initial]
angular_velocity = [10.0, 4.0, 0.0]
[solve]
dt = {}
gravity = [0.0, 0.0, 0.0]
max_iters = 100
"#,
        1.0 / 24.0
    );
    let (mut sim, prep) = sim_from(&text);
    let youngs = prep.materials.youngs();
    let (lo, hi) = youngs
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), &y| (a.min(y), b.max(y)));
    assert!(
        hi / lo >= 1e5,
        "the scene should have a 1e5 stiffness contrast"
    );
    let e0 = sim.total_energy().unwrap();
    let mut e = e0;
    for step in 0..500 {
        sim.step()
            .unwrap_or_else(|err| panic!("step {step}: {err}"));
        assert!(sim.x.iter().all(|v| v.is_finite()), "NaN at step {step}");
        let en = sim.total_energy().unwrap();
        assert!(
            en <= e + 1e-8 * e0,
            "energy grew at step {step}: {e} -> {en}"
        );
        e = en;
    }
}
