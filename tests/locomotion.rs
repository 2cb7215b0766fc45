//! Modal actuation, ground contact and gaits (issue 16), in the reduced integrator and the
//! full-space reference: zero activation is the passive step exactly; with the full basis the
//! actuated reduced step is the full-space step; a dropped body comes to rest on the floor
//! without gaining energy and a block sliding with friction stops where Coulomb's μg
//! deceleration says (both integrators); without friction the muscles cannot move the centre of
//! mass; the reduced walk follows the full-space one; gaits and searches are bit-identical on 1
//! and 2 threads; 10,000 steps stay stable; the shipped gaits walk; bad input is named.

mod common;

use romflex::actuation::{Actuation, Signal, Sinusoid, actuation_modes};
use romflex::body::Body;
use romflex::cubature::Clusters;
use romflex::fem::{Material, MaterialField};
use romflex::mesh::TetMesh;
use romflex::mesh::generate::box_mesh;
use romflex::run::Simulator;
use romflex::scene::SolveKind;
use romflex::sim::contact::{Contact, Plane, contact_points};
use romflex::sim::{MassKind, SimConfig};
use romflex::subspace::ModeKind;

fn material(youngs: f64) -> Material {
    Material {
        youngs,
        poisson: 0.3,
        density: 1000.0,
    }
}

/// A spinning, stretching initial velocity: v = ω × x + s x.
fn swirl(mesh: &TetMesh) -> Vec<f64> {
    mesh.vertices
        .iter()
        .flat_map(|x| [-2.0 * x[1] + 0.5 * x[0], 2.0 * x[0], 0.3 * x[2]])
        .collect()
}

fn config(iters: usize) -> SimConfig {
    SimConfig {
        dt: 0.01,
        gravity: [0.0, 0.0, -9.81],
        newton_tol: 1e-15,
        max_newton_iters: iters,
        ..SimConfig::default()
    }
}

#[test]
fn zero_activation_is_the_passive_step_with_the_active_stiffness_added() {
    let mesh = box_mesh([0.6, 0.3, 0.2], [6, 3, 2]).unwrap();
    let (e, gamma_ratio) = (1e5, 0.5);
    let passive = Body::builder(mesh.vertices.clone(), mesh.tets.clone())
        .unwrap()
        .material(material(e * (1.0 + gamma_ratio)))
        .unwrap()
        .velocity(swirl(&mesh))
        .unwrap()
        .build()
        .unwrap();
    let modes = passive
        .eigenmodes(ModeKind::Skinning, 5, MassKind::Lumped, None)
        .unwrap();
    let clusters = passive.clusters(&modes, 12, 0).unwrap();
    let mu = material(e).lame().mu;
    let act_modes = actuation_modes(
        &mesh,
        &MaterialField::uniform(material(e), mesh.num_tets()),
        &[0, 2],
        0.3,
        None,
    )
    .unwrap();
    let actuated = Body::builder(mesh.vertices.clone(), mesh.tets.clone())
        .unwrap()
        .material(material(e))
        .unwrap()
        .velocity(swirl(&mesh))
        .unwrap()
        .actuation(Actuation {
            modes: act_modes.modes.clone(),
            stiffness: vec![gamma_ratio * mu; mesh.num_tets()],
            clusters: clusters.clone(),
            signal: Signal::single(vec![
                Sinusoid {
                    amplitude: 0.0,
                    period: 0.3,
                    phase: 0.0,
                },
                Sinusoid {
                    amplitude: 0.0,
                    period: 0.5,
                    phase: 0.1,
                },
            ]),
        })
        .unwrap()
        .build()
        .unwrap();
    let mut a = passive
        .reduced_sim(modes.basis.clone(), &clusters, config(8))
        .unwrap();
    let mut b = actuated
        .reduced_sim(modes.basis.clone(), &clusters, config(8))
        .unwrap();
    for _ in 0..60 {
        a.step().unwrap();
        b.step().unwrap();
    }
    let (xa, xb) = (a.displacement(), b.displacement());
    let scale = xa.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let diff = xa
        .iter()
        .zip(&xb)
        .fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
    assert!(scale > 0.1, "the body must move ({scale})");
    assert!(
        diff < 1e-9 * scale,
        "actuated at a = 0 differs by {diff:e} (scale {scale})"
    );
    // And a non-zero activation does change the motion.
    let mut c = actuated
        .reduced_sim(modes.basis.clone(), &clusters, config(8))
        .unwrap();
    c.set_signal(Signal::single(vec![
        Sinusoid {
            amplitude: 1.0,
            period: 0.3,
            phase: 0.0,
        },
        Sinusoid {
            amplitude: 0.5,
            period: 0.5,
            phase: 0.1,
        },
    ]))
    .unwrap();
    for _ in 0..60 {
        c.step().unwrap();
    }
    let moved = c
        .displacement()
        .iter()
        .zip(&xb)
        .fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
    assert!(moved > 1e-3 * scale, "activation had no effect ({moved:e})");
}

/// A free box of `size` with its bottom at `lift` above the floor z = 0.
fn box_above_floor(size: [f64; 3], cells: [usize; 3], lift: f64) -> TetMesh {
    let mut mesh = box_mesh(size, cells).unwrap();
    mesh.vertices.iter_mut().for_each(|v| v[2] += lift);
    mesh
}

fn floor_body(mesh: &TetMesh, friction: f64, points: usize, velocity: Vec<f64>) -> Body {
    let plane = Plane::new([0.0, 0.0, 0.0], [0.0, 0.0, 1.0]).unwrap();
    Body::builder(mesh.vertices.clone(), mesh.tets.clone())
        .unwrap()
        .material(material(1e5))
        .unwrap()
        .velocity(velocity)
        .unwrap()
        .contact(Contact {
            plane,
            friction,
            vertices: contact_points(mesh, &plane, points).unwrap(),
        })
        .unwrap()
        .build()
        .unwrap()
}

/// The reduced simulation of `body` in `modes` skinning modes and per-tet clusters, and the
/// full-space one, behind one interface.
fn both_sims(body: &Body, modes: usize, iters: usize) -> Vec<(&'static str, Simulator)> {
    let sub = body
        .eigenmodes(ModeKind::Skinning, modes, MassKind::Lumped, None)
        .unwrap();
    let clusters = body.clusters(&sub, 10, 0).unwrap();
    let reduced = body
        .reduced_sim(sub.basis.clone(), &clusters, config(iters))
        .unwrap();
    let full_config = SimConfig {
        newton_tol: 1e-10,
        max_newton_iters: 100,
        ..config(iters)
    };
    let full = body.full_space_sim(full_config).unwrap();
    vec![
        ("reduced", Simulator::Reduced(Box::new(reduced))),
        ("full", Simulator::Full(Box::new(full))),
    ]
}

#[test]
fn a_dropped_body_comes_to_rest_on_the_floor_without_gaining_energy() {
    let mesh = box_above_floor([0.4, 0.4, 0.2], [4, 4, 2], 0.05);
    let n = mesh.num_vertices();
    let body = floor_body(&mesh, 0.5, 40, vec![0.0; 3 * n]);
    // The fall's energy scale: m g × 5 cm. Roundoff aside, a step may only lose energy.
    let mass: f64 = 1000.0 * 0.4 * 0.4 * 0.2;
    let scale = mass * 9.81 * 0.05;
    for (name, mut sim) in both_sims(&body, 4, 10) {
        let e0 = sim.total_energy().unwrap().unwrap();
        let (mut worst_rise, mut deepest, mut prev) = (f64::NEG_INFINITY, 0.0f64, e0);
        for _ in 0..200 {
            sim.step(SolveKind::Dynamic).unwrap();
            let e = sim.total_energy().unwrap().unwrap();
            worst_rise = worst_rise.max(e - prev);
            prev = e;
            let x = sim.positions();
            for &v in &body.contact.as_ref().unwrap().vertices {
                deepest = deepest.max(-x[3 * v + 2]);
            }
        }
        assert!(
            e0 - prev > 0.5 * scale,
            "{name}: the body never fell ({e0} → {prev})"
        );
        // The full-space springs give way 1e-4 of the vertex's own stiffness.
        let depth_bound = if name == "full" { 1e-6 } else { 1e-10 };
        assert!(
            deepest < depth_bound,
            "{name}: a contact point sank {deepest:e} m"
        );
        assert!(
            worst_rise < 1e-6 * scale,
            "{name}: energy rose by {worst_rise:e} J in a step"
        );
        let v = sim.velocities();
        let kinetic: f64 = 0.5 * mass / n as f64 * v.iter().map(|x| x * x).sum::<f64>();
        assert!(
            kinetic < 1e-9 * scale,
            "{name}: still moving: kinetic {kinetic:e} J"
        );
        // It rests on its contact points (the others may sag between them in full space).
        let x = sim.positions();
        let z_min = body
            .contact
            .as_ref()
            .unwrap()
            .vertices
            .iter()
            .map(|&v| x[3 * v + 2])
            .fold(f64::INFINITY, f64::min);
        assert!(
            z_min.abs() < depth_bound,
            "{name}: resting {z_min} m from the floor"
        );
    }
}

#[test]
fn a_sliding_block_stops_within_coulombs_distance() {
    let mesh = box_above_floor([0.3, 0.3, 0.1], [3, 3, 1], 0.0);
    let n = mesh.num_vertices();
    let (v0, mu, g, h) = (1.0, 0.3, 9.81, 0.01);
    let velocity: Vec<f64> = (0..n).flat_map(|_| [v0, 0.0, 0.0]).collect();
    let bottom = mesh.vertices.iter().filter(|v| v[2] == 0.0).count();
    let body = floor_body(&mesh, mu, 16, velocity);
    assert!(bottom >= 16);
    let com = |x: &[f64]| x.chunks(3).map(|p| p[0]).sum::<f64>() / n as f64;
    let x0 = com(&mesh.vertices.iter().flatten().copied().collect::<Vec<_>>());
    for (name, mut sim) in both_sims(&body, 1, 10) {
        // Stopped: the mean velocity is below one step's Coulomb decrement μgh.
        let mut stopped_at = None;
        for step in 1..=100 {
            sim.step(SolveKind::Dynamic).unwrap();
            let vx = sim.velocities().chunks(3).map(|v| v[0]).sum::<f64>() / n as f64;
            if vx < 0.5 * mu * g * h {
                stopped_at = Some(step);
                break;
            }
        }
        let steps = stopped_at.expect("the block never stopped");
        let t_stop = v0 / (mu * g);
        assert!(
            (steps as f64 * h - t_stop).abs() <= h,
            "{name}: stopped after {steps} steps, Coulomb says {t_stop} s"
        );
        // Implicit Euler updates the velocity before the position: the discrete stopping
        // distance is v0²/(2μg) − v0 h/2.
        let travel = com(&sim.positions()) - x0;
        let predicted = v0 * v0 / (2.0 * mu * g) - 0.5 * v0 * h;
        // Full space resolves the block's own deformation under the sliding load (its front
        // presses harder), which the 1-mode subspace cannot: it stops 0.8 % short.
        let tol = if name == "full" { 2e-2 } else { 3e-3 };
        assert!(
            (travel - predicted).abs() < tol * predicted,
            "{name}: slid {travel} m, Coulomb says {predicted} m"
        );
        // Static friction holds it: 100 more steps move it by less than 1 mm.
        for _ in 0..100 {
            sim.step(SolveKind::Dynamic).unwrap();
        }
        let drift = (com(&sim.positions()) - x0 - travel).abs();
        assert!(drift < 1e-3, "{name}: crept {drift} m after stopping");
    }
}

fn quadruped(friction: f64, extra: &str) -> String {
    common::quadruped_scene(friction, extra)
}

fn walker(text: &str) -> romflex::gait::scene::SceneWalker {
    let scene = romflex::scene::Scene::from_str(text, std::path::Path::new("test.toml")).unwrap();
    romflex::gait::scene::scene_walker(&scene).unwrap()
}

#[test]
fn on_a_frictionless_floor_the_muscles_cannot_move_the_centre_of_mass_sideways() {
    // No horizontal force acts without friction (the active energy is translation invariant,
    // the floor pushes along its normal only): the centre of mass may bob, not travel.
    let slippery = walker(&quadruped(0.0, ""));
    let r = slippery.walker.rollout(&slippery.signal).unwrap();
    assert!(r.contacts > 0);
    let drift = r
        .com
        .iter()
        .map(|c| ((c[0] - r.com[0][0]).powi(2) + (c[1] - r.com[0][1]).powi(2)).sqrt())
        .fold(0.0f64, f64::max);
    let bob = r
        .com
        .iter()
        .map(|c| (c[2] - r.com[0][2]).abs())
        .fold(0.0f64, f64::max);
    assert!(bob > 1e-3, "the body should move ({bob})");
    assert!(
        drift < 1e-12,
        "the centre of mass slid {drift:e} m on a frictionless floor"
    );
    // With friction the same muscles walk.
    let grippy = walker(&quadruped(0.8, ""));
    let w = grippy.walker.rollout(&grippy.signal).unwrap();
    assert!(
        w.displacement.abs() > 0.08,
        "no travel with friction: {}",
        w.displacement
    );
}

#[test]
fn a_gait_and_a_search_are_bit_identical_on_one_and_two_threads() {
    let sw = walker(&quadruped(0.8, "steps = 60"));
    let opts = romflex::gait::OptimizeOptions {
        generations: 2,
        population: 6,
        seed: 5,
        sigma: 0.25,
    };
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let r = sw.walker.rollout(&sw.signal).unwrap();
                let o =
                    romflex::gait::optimize(&sw.walker, &sw.space, &opts, |_, _| Ok(())).unwrap();
                (r.com, o.best_signal, o.best_objective)
            })
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.0, two.0, "COM paths differ");
    assert_eq!(one.1, two.1, "best gaits differ");
    assert_eq!(one.2.to_bits(), two.2.to_bits());
    // The simulation's own parallel step agrees with the one-thread step, bit for bit.
    let mut sims = Vec::new();
    for threads in [1, 2] {
        let scene =
            romflex::scene::Scene::from_str(&quadruped(0.8, ""), std::path::Path::new("t.toml"))
                .unwrap();
        let prep = romflex::scene::prepare(&scene).unwrap();
        let (sim, _) = romflex::run::build_simulator(&scene, &prep).unwrap();
        let romflex::run::Simulator::Reduced(mut sim) = sim else {
            panic!("reduced")
        };
        let x = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                for _ in 0..40 {
                    sim.step().unwrap();
                }
                sim.positions()
            });
        sims.push(x);
    }
    assert_eq!(sims[0], sims[1]);
}

#[test]
fn bad_gait_input_names_the_parameter() {
    let err = |text: &str| {
        let scene = romflex::scene::Scene::from_str(text, std::path::Path::new("test.toml"));
        match scene {
            Err(e) => e.to_string(),
            Ok(s) => match romflex::gait::scene::scene_walker(&s) {
                Err(e) => e.to_string(),
                Ok(_) => panic!("accepted: {text}"),
            },
        }
    };
    let base = quadruped(0.8, "");
    let cases = [
        (
            base.replace("modes = [0, 1, 2, 3]", "modes = [0, 1, 2, 3]\nsignals = [[{ amplitude = 1.0, period = -0.5 }], [], [], []]"),
            "period",
        ),
        (base.replace("modes = [0, 1, 2, 3]", "modes = [0, 400]"), "actuation.modes"),
        (base.replace("modes = [0, 1, 2, 3]", "modes = []"), "actuation.modes"),
        (base.replace("friction = 0.8", "friction = -0.1"), "contact.friction"),
        (
            base.replace("friction = 0.8", "friction = 0.8\npoint = [0.0, 0.0, 0.05]"),
            "inside the ground",
        ),
        (base.replace("direction = [1.0, 0.0, 0.0]", "direction = [0.0, 0.0, 0.0]"), "gait.direction"),
        (base.replace("integrator = \"reduced\"", "integrator = \"full\""), "integrator"),
    ];
    for (text, want) in cases {
        let e = err(&text);
        assert!(e.contains(want), "expected `{want}` in: {e}");
    }
}

/// An actuated free body (no floor) with every DOF a basis column and every tet a cluster: the
/// reduced local-global step and the full-space Newton step solve the same implicit Euler
/// problem, so they must agree (both converged tightly).
#[test]
fn with_the_full_basis_the_actuated_reduced_step_is_the_full_space_step() {
    use romflex::subspace::DenseBasis;
    use std::sync::Arc;
    let mesh = box_mesh([0.6, 0.2, 0.2], [3, 1, 1]).unwrap();
    let (n, nt) = (mesh.num_vertices(), mesh.num_tets());
    let mat = Material {
        youngs: 1e5,
        poisson: 0.0,
        density: 1000.0,
    };
    let field = MaterialField::uniform(mat, nt);
    let modes = actuation_modes(&mesh, &field, &[0, 1], 0.3, None).unwrap();
    let actuation = Actuation {
        modes: modes.modes,
        stiffness: vec![0.7 * mat.lame().mu; nt],
        clusters: Clusters {
            of_tet: (0..nt as u32).map(|t| t % 2).collect(),
            count: 2,
        },
        signal: Signal::single(vec![
            Sinusoid {
                amplitude: 1.0,
                period: 0.2,
                phase: 0.0,
            },
            Sinusoid {
                amplitude: 0.7,
                period: 0.3,
                phase: 0.3,
            },
        ]),
    };
    let body = Body::builder(mesh.vertices.clone(), mesh.tets.clone())
        .unwrap()
        .material(mat)
        .unwrap()
        .energy(romflex::fem::EnergyModel::Arap)
        .actuation(actuation)
        .unwrap()
        .build()
        .unwrap();
    let config = SimConfig {
        dt: 0.01,
        gravity: [0.0; 3],
        newton_tol: 1e-12,
        max_newton_iters: 2000,
        anderson_depth: 5,
        ..SimConfig::default()
    };
    let mut full = body.full_space_sim(config).unwrap();
    let basis = Arc::new(DenseBasis {
        columns: faer::Mat::<f64>::identity(3 * n, 3 * n),
    });
    let mut reduced = body
        .reduced_sim(basis, &Clusters::per_tet(nt), config)
        .unwrap();
    let mut worst = 0.0f64;
    for step in 0..30 {
        let fs = full.step().unwrap();
        let rs = reduced.step().unwrap();
        assert!(fs.converged && rs.converged, "step {step}: {fs:?} {rs:?}");
        let scale = full
            .displacement()
            .iter()
            .fold(0.0f64, |a, b| a.max(b.abs()));
        let diff = reduced
            .positions()
            .iter()
            .zip(&full.x)
            .fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
        worst = worst.max(diff / scale);
    }
    assert!(
        worst < 1e-10,
        "reduced and full space differ by {worst:e} (relative)"
    );
}

/// The walk of the reduced model against the full-space reference, same gait (the scene's
/// travelling wave), same contact rule, on a coarse quadruped: over the first 0.6 s the centres
/// of mass travel alike.
#[test]
fn the_reduced_walk_follows_the_full_space_walk() {
    let text = quadruped(0.8, "")
        .replace("cells = [12, 6, 5]", "cells = [8, 4, 3]")
        .replace("modes = 8", "modes = 16")
        .replace("clusters = 30", "clusters = 60");
    let scene = romflex::scene::Scene::from_str(&text, std::path::Path::new("test.toml")).unwrap();
    let body = romflex::scene::prepare(&scene).unwrap();
    let n = body.mesh.num_vertices();
    let masses = body.dof_mass().unwrap();
    let total: f64 = masses.iter().step_by(3).sum();
    let com = |x: &[f64]| {
        let mut c = [0.0; 3];
        for v in 0..n {
            for d in 0..3 {
                c[d] += masses[3 * v] * x[3 * v + d] / total;
            }
        }
        c
    };
    let (mut reduced, _) = romflex::run::build_simulator(&scene, &body).unwrap();
    let mut full = Simulator::Full(Box::new(
        body.full_space_sim(SimConfig {
            newton_tol: 1e-8,
            max_newton_iters: 200,
            ..scene.spec.sim_config()
        })
        .unwrap(),
    ));
    let c0 = com(&reduced.positions());
    let mut gap = 0.0f64;
    let (mut cr, mut cf) = (c0, c0);
    for _ in 0..60 {
        assert!(reduced.step(SolveKind::Dynamic).unwrap().iterations > 0);
        assert!(full.step(SolveKind::Dynamic).unwrap().converged);
        (cr, cf) = (com(&reduced.positions()), com(&full.positions()));
        gap = gap.max(((cr[0] - cf[0]).powi(2) + (cr[1] - cf[1]).powi(2)).sqrt());
    }
    let forward = |c: [f64; 3]| c[0] - c0[0];
    let (f, r) = (forward(cf), forward(cr));
    assert!(f.abs() > 0.05, "the full-space body hardly moved ({f} m)");
    // Measured: 0.091 m against 0.099 m, paths at most 3.4 cm apart.
    assert!(
        (r - f).abs() < 0.15 * f.abs(),
        "reduced travelled {r} m, full space {f} m"
    );
    assert!(gap < 0.6 * f.abs(), "the paths parted by {gap} m");
}

/// 10,000 steps of walking at h = 1/60 and 1/100 s: the state stays finite, the contact points
/// stay out of the ground, and the body neither flies off nor gains energy without bound.
#[test]
fn walking_is_stable_over_ten_thousand_steps() {
    for dt in [1.0 / 60.0, 1.0 / 100.0] {
        let text = quadruped(0.8, "").replace("dt = 0.01", &format!("dt = {dt}"));
        let scene = romflex::scene::Scene::from_str(&text, std::path::Path::new("t.toml")).unwrap();
        let body = romflex::scene::prepare(&scene).unwrap();
        let (sim, _) = romflex::run::build_simulator(&scene, &body).unwrap();
        let Simulator::Reduced(mut sim) = sim else {
            panic!("reduced")
        };
        let points = body.contact.as_ref().unwrap().vertices.clone();
        let (mut deepest, mut top, mut peak_early, mut peak_late) =
            (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for step in 0..10_000 {
            sim.step().unwrap();
            let x = sim.positions();
            assert!(
                x.iter().all(|v| v.is_finite()),
                "dt {dt}: step {step} not finite"
            );
            for &v in &points {
                deepest = deepest.max(-x[3 * v + 2]);
            }
            top = top.max(x.chunks(3).map(|p| p[2]).fold(f64::NEG_INFINITY, f64::max));
            let v = sim.velocities();
            let kinetic: f64 = v.iter().map(|a| a * a).sum();
            if step < 1000 {
                peak_early = peak_early.max(kinetic);
            } else {
                peak_late = peak_late.max(kinetic);
            }
        }
        assert!(
            deepest < 1e-10,
            "dt {dt}: a contact point sank {deepest:e} m"
        );
        assert!(top < 0.6, "dt {dt}: the body rose to {top} m (0.3 m tall)");
        assert!(
            peak_late < 1.5 * peak_early,
            "dt {dt}: motion grew: Σv² {peak_late:.3e} late against {peak_early:.3e} early"
        );
    }
}

/// The shipped scenes replay their searched gaits: the quadruped walks at least two body
/// lengths in 5 s without turning more than 37° (measured 4.4 and 28°), the octopus crawls.
#[test]
fn the_shipped_gaits_walk() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let scene = romflex::scene::Scene::load(&root.join("data/locomotion_quadruped.toml")).unwrap();
    let sw = romflex::gait::scene::scene_walker(&scene).unwrap();
    let r = sw.walker.rollout(&sw.signal).unwrap();
    let lengths = r.displacement / sw.body_length;
    assert!(
        lengths >= 2.0,
        "the quadruped walked {lengths} body lengths"
    );
    assert!(
        r.alignment >= 0.8,
        "the quadruped turned: alignment {}",
        r.alignment
    );
    if common::shared_data("meshes/octopus_1k.mesh").is_some() {
        let scene =
            romflex::scene::Scene::load(&root.join("data/locomotion_octopus.toml")).unwrap();
        let sw = romflex::gait::scene::scene_walker(&scene).unwrap();
        let r = sw.walker.rollout(&sw.signal).unwrap();
        let lengths = r.displacement / sw.body_length;
        // Measured 0.41 body lengths, alignment 0.62.
        assert!(lengths >= 0.2, "the octopus crawled {lengths} body lengths");
        assert!(
            r.alignment >= 0.4,
            "the octopus turned: alignment {}",
            r.alignment
        );
    }
}

/// A planar slab (`subspace.planar = "y"`): its motion has no y component at all, its actuation
/// modes are in-plane, and it still walks in the plane.
#[test]
fn a_planar_slab_walks_in_its_plane() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut scene = romflex::scene::Scene::load(&root.join("data/locomotion_slab.toml")).unwrap();
    scene.spec.mesh.box_.as_mut().unwrap().cells = [24, 1, 8];
    let body = romflex::scene::prepare(&scene).unwrap();
    let act = body.actuation.as_ref().unwrap();
    for j in 0..act.modes.ncols() {
        assert!((0..body.mesh.num_vertices()).all(|v| act.modes[(3 * v + 1, j)] == 0.0));
        let size = act.modes.col(j).iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(size > 0.0);
    }
    let sw = romflex::gait::scene::scene_walker(&scene).unwrap();
    let signal = romflex::actuation::Signal::single(vec![
        Sinusoid {
            amplitude: 1.0,
            period: 0.2,
            phase: 0.0,
        },
        Sinusoid {
            amplitude: 1.0,
            period: 0.2,
            phase: 0.25,
        },
    ]);
    let r = sw.walker.rollout(&signal).unwrap();
    assert!(
        r.com.iter().all(|c| c[1] == r.com[0][1]),
        "the slab left its plane"
    );
    assert!(
        r.displacement.abs() > 0.01,
        "the slab did not move ({})",
        r.displacement
    );
}

/// `[gait] lateral_penalty` charges sideways travel against forward travel, nothing else.
#[test]
fn the_lateral_penalty_charges_sideways_travel() {
    let mut sw = walker(&quadruped(0.8, "steps = 60"));
    let free = sw.walker.rollout(&sw.signal).unwrap();
    sw.walker.lateral_penalty = 1.0;
    let charged = sw.walker.rollout(&sw.signal).unwrap();
    assert_eq!(free.com, charged.com);
    assert!(free.lateral.abs() > 0.0);
    let expect = (free.displacement - free.lateral.abs()) * free.alignment;
    assert_eq!(charged.objective.to_bits(), expect.to_bits());
    let e = romflex::scene::Scene::from_str(
        &quadruped(0.8, "lateral_penalty = -1.0"),
        std::path::Path::new("t.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("gait.lateral_penalty"), "{e}");
}
