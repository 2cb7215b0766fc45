//! The builder API (`romflex::body`) and the step interface: bodies made from plain arrays
//! equal the scene path's, live rig poses equal the baked animation, saved states continue bit
//! for bit, per-step forces act like constant loads, and bad inputs name the argument.

mod common;

use romflex::body::{Body, Leak};
use romflex::fem::{Material, MaterialField};
use romflex::sim::{FullSpaceSim, ReducedSim, StepInput};
use romflex::subspace::{ModeKind, Subspace};
use std::path::Path;

/// The rig demo (two bones, one swinging), shortened and with a momentum leak.
fn rig_scene() -> (romflex::scene::Scene, Body) {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("data/demo_rig.toml"))
            .unwrap()
            .replace("cells = [20, 4, 4]", "cells = [10, 2, 2]")
            .replace("steps = 250", "steps = 30");
    common::load(&text)
}

fn reduced(body: &Body, spec: &romflex::scene::SceneSpec, modes: usize) -> ReducedSim {
    let sub = body
        .eigenmodes(ModeKind::Skinning, modes, spec.solve.mass, None)
        .unwrap();
    let clusters = body.clusters(&sub, 20, 0).unwrap();
    body.reduced_sim(sub.basis.clone(), &clusters, spec.sim_config())
        .unwrap()
}

/// The same body as the scene's, rebuilt from its arrays alone (pins as indices, materials per
/// tet, rig weights and animation as values).
fn from_arrays(prep: &Body, leak_length: f64) -> Body {
    let pins: Vec<usize> = (0..prep.mesh.num_vertices())
        .filter(|&v| prep.pinned[v])
        .collect();
    let mut b = Body::builder(prep.mesh.vertices.clone(), prep.mesh.tets.clone())
        .unwrap()
        .materials(MaterialField {
            materials: prep.materials.materials.clone(),
        })
        .unwrap()
        .energy(prep.energy)
        .pin(&pins)
        .unwrap()
        .loads(prep.loads.clone())
        .unwrap()
        .velocity(prep.velocity.clone())
        .unwrap();
    if let Some(r) = &prep.rig {
        // The leak is rebuilt by the builder from the same diffusion time the scene used.
        let time = (leak_length * prep.mesh.diameter()).powi(2);
        b = b
            .rig(
                r.rig.weights.clone(),
                Some(r.rig.animation.clone()),
                Leak::DiffusionTime(time),
            )
            .unwrap();
    }
    b.build().unwrap()
}

#[test]
fn a_body_built_from_arrays_runs_bit_for_bit_like_the_scene() {
    let (scene, prep) = rig_scene();
    let spec = &scene.spec;
    let body = from_arrays(&prep, spec.rig.as_ref().unwrap().leak_length);
    assert_eq!(
        body.rig.as_ref().unwrap().leak,
        prep.rig.as_ref().unwrap().leak
    );
    let (mut a, mut b) = (reduced(&prep, spec, 6), reduced(&body, spec, 6));
    let (mut fa, mut fb) = (
        prep.full_space_sim(spec.sim_config()).unwrap(),
        body.full_space_sim(spec.sim_config()).unwrap(),
    );
    for _ in 0..15 {
        a.step().unwrap();
        b.step().unwrap();
        fa.step().unwrap();
        fb.step().unwrap();
    }
    assert_eq!(a.positions(), b.positions());
    assert_eq!(fa.x, fb.x);
    assert!(
        a.coordinates().iter().any(|&z| z != 0.0),
        "the rig made secondary motion"
    );
}

/// Every rig coordinate p_{n+1} of the baked animation, at the times the integrators step to
/// (t_{n+1} = t_n + h, accumulated as they do).
fn baked_poses(prep: &Body, dt: f64, steps: usize) -> Vec<Vec<f64>> {
    let anim = &prep.rig.as_ref().unwrap().rig.animation;
    let mut t = 0.0;
    (0..steps)
        .map(|_| {
            let p = anim.coordinates_at(t + dt).unwrap();
            t += dt;
            p
        })
        .collect()
}

#[test]
fn live_rig_poses_reproduce_the_baked_animation() {
    let (scene, prep) = rig_scene();
    let spec = &scene.spec;
    let poses = baked_poses(&prep, spec.solve.dt, 25);
    let leak_length = spec.rig.as_ref().unwrap().leak_length;
    // The live body has the same weights and no animation: its bones rest until driven.
    let live = Body::builder(prep.mesh.vertices.clone(), prep.mesh.tets.clone())
        .unwrap()
        .materials(MaterialField {
            materials: prep.materials.materials.clone(),
        })
        .unwrap()
        .rig(
            prep.rig.as_ref().unwrap().rig.weights.clone(),
            None,
            Leak::DiffusionTime((leak_length * prep.mesh.diameter()).powi(2)),
        )
        .unwrap()
        .build()
        .unwrap();
    let (mut baked, mut driven) = (reduced(&prep, spec, 6), reduced(&live, spec, 6));
    // The demo's rig is moving at t = 0 (the baked run starts with its velocity); a live rig
    // starts at rest, so it is given the baked run's start through its state.
    assert_ne!(baked.state(), driven.state());
    driven.set_state(&baked.state()).unwrap();
    let (mut fbaked, mut fdriven) = (
        prep.full_space_sim(spec.sim_config()).unwrap(),
        live.full_space_sim(spec.sim_config()).unwrap(),
    );
    fdriven.set_state(&fbaked.state()).unwrap();
    for p in &poses {
        baked.step().unwrap();
        driven.step_with(StepInput::rig(p)).unwrap();
        fbaked.step().unwrap();
        fdriven.step_with(StepInput::rig(p)).unwrap();
    }
    assert_eq!(baked.positions(), driven.positions());
    assert_eq!(fbaked.x, fdriven.x);
    // A different pose sequence moves the body differently (the pose is really read).
    let mut other = reduced(&live, spec, 6);
    other.set_state(&reduced(&prep, spec, 6).state()).unwrap();
    for p in &poses {
        let half: Vec<f64> = p.iter().map(|v| 0.5 * v).collect();
        other.step_with(StepInput::rig(&half)).unwrap();
    }
    assert_ne!(other.positions(), driven.positions());
}

fn run_reduced(sim: &mut ReducedSim, steps: usize) -> Vec<Vec<f64>> {
    (0..steps)
        .map(|_| {
            sim.step().unwrap();
            sim.positions()
        })
        .collect()
}

fn run_full(sim: &mut FullSpaceSim, steps: usize) -> Vec<Vec<f64>> {
    (0..steps)
        .map(|_| {
            sim.step().unwrap();
            sim.x.clone()
        })
        .collect()
}

#[test]
fn saved_states_continue_bit_for_bit_and_reset_restarts() {
    let (scene, prep) = rig_scene();
    let spec = &scene.spec;
    let mut red = reduced(&prep, spec, 6);
    let first = run_reduced(&mut red, 10);
    // Through JSON, as a worker process would receive it.
    let json = serde_json::to_string(&red.state()).unwrap();
    let later = run_reduced(&mut red, 10);
    red.set_state(&serde_json::from_str(&json).unwrap())
        .unwrap();
    assert_eq!(run_reduced(&mut red, 10), later);
    red.reset().unwrap();
    assert_eq!(run_reduced(&mut red, 10), first);

    let mut full = prep.full_space_sim(spec.sim_config()).unwrap();
    let first = run_full(&mut full, 5);
    let saved = serde_json::to_string(&full.state()).unwrap();
    let later = run_full(&mut full, 5);
    full.set_state(&serde_json::from_str(&saved).unwrap())
        .unwrap();
    assert_eq!(run_full(&mut full, 5), later);
    full.reset().unwrap();
    assert_eq!(run_full(&mut full, 5), first);
}

/// A cantilever under gravity, from arrays: pins by index.
fn cantilever(loads: Option<Vec<f64>>) -> Body {
    let mesh = romflex::mesh::generate::box_mesh([1.0, 0.2, 0.2], [10, 2, 2]).unwrap();
    let pins: Vec<usize> = (0..mesh.num_vertices())
        .filter(|&v| mesh.vertices[v][0] == 0.0)
        .collect();
    let mut b = Body::builder(mesh.vertices, mesh.tets)
        .unwrap()
        .material(Material {
            youngs: 1e5,
            poisson: 0.3,
            density: 1e3,
        })
        .unwrap()
        .pin(&pins)
        .unwrap();
    if let Some(l) = loads {
        b = b.loads(l).unwrap();
    }
    b.build().unwrap()
}

/// A downward load on the free end's vertices (flat 3n).
fn tip_load(body: &Body, total: f64) -> Vec<f64> {
    let tip: Vec<usize> = (0..body.mesh.num_vertices())
        .filter(|&v| body.mesh.vertices[v][0] == 1.0)
        .collect();
    let mut f = vec![0.0; 3 * body.mesh.num_vertices()];
    for &v in &tip {
        f[3 * v + 2] = total / tip.len() as f64;
    }
    f
}

#[test]
fn per_step_forces_act_like_constant_loads() {
    let config = romflex::sim::SimConfig {
        gravity: [0.0; 3],
        newton_tol: 1e-10,
        ..Default::default()
    };
    let plain = cantilever(None);
    let f = tip_load(&plain, -50.0);
    let loaded = cantilever(Some(f.clone()));
    let (mut a, mut b) = (
        plain.full_space_sim(config).unwrap(),
        loaded.full_space_sim(config).unwrap(),
    );
    let sub_a = plain
        .eigenmodes(ModeKind::Skinning, 5, config.mass, None)
        .unwrap();
    let cl = plain.clusters(&sub_a, 15, 0).unwrap();
    let (mut ra, mut rb) = (
        plain.reduced_sim(sub_a.basis.clone(), &cl, config).unwrap(),
        loaded
            .reduced_sim(sub_a.basis.clone(), &cl, config)
            .unwrap(),
    );
    for _ in 0..10 {
        a.step_with(StepInput::forces(&f)).unwrap();
        b.step().unwrap();
        ra.step_with(StepInput::forces(&f)).unwrap();
        rb.step().unwrap();
    }
    let rel = |x: &[f64], y: &[f64], rest: &[f64]| {
        let d: f64 = x.iter().zip(y).map(|(a, b)| (a - b).powi(2)).sum::<f64>();
        let u: f64 = y
            .iter()
            .zip(rest)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>();
        (d / u).sqrt()
    };
    let rest: Vec<f64> = plain.mesh.vertices.iter().flatten().copied().collect();
    assert!(rel(&a.x, &b.x, &rest) < 1e-9, "{}", rel(&a.x, &b.x, &rest));
    let (pa, pb) = (ra.positions(), rb.positions());
    assert!(rel(&pa, &pb, &rest) < 1e-9, "{}", rel(&pa, &pb, &rest));
    // The load bent the beam downwards, and the force applies to that step only.
    let tip_z = |x: &[f64]| x[3 * (plain.mesh.num_vertices() - 1) + 2] - rest[rest.len() - 1];
    assert!(tip_z(&a.x) < -1e-3, "tip moved {}", tip_z(&a.x));
    let mut c = plain.full_space_sim(config).unwrap();
    c.step_with(StepInput::forces(&f)).unwrap();
    let once = c.state();
    c.step().unwrap();
    let mut d = plain.full_space_sim(config).unwrap();
    d.set_state(&once).unwrap();
    d.step_with(StepInput::forces(&f)).unwrap();
    assert_ne!(c.x, d.x, "a force given to one step must not stay on");
}

#[test]
fn bad_api_inputs_name_the_argument() {
    let body = cantilever(None);
    let config = romflex::sim::SimConfig::default();
    let mut full = body.full_space_sim(config).unwrap();
    let n3 = 3 * body.mesh.num_vertices();
    let msg = |e: romflex::Error| e.to_string();
    let e = msg(full
        .step_with(StepInput::forces(&vec![0.0; n3 - 1]))
        .unwrap_err());
    assert!(e.contains("forces") && e.contains(&format!("{n3}")), "{e}");
    let mut nan = vec![0.0; n3];
    nan[7] = f64::NAN;
    let e = msg(full.step_with(StepInput::forces(&nan)).unwrap_err());
    assert!(e.contains("forces") && e.contains("entry 7"), "{e}");
    let e = msg(full.step_with(StepInput::rig(&[0.0; 12])).unwrap_err());
    assert!(e.contains("rig pose") && e.contains("no rig"), "{e}");
    let mut state = full.state();
    state.velocities.pop();
    let e = msg(full.set_state(&state).unwrap_err());
    assert!(e.contains("state.velocities"), "{e}");

    let (scene, prep) = rig_scene();
    let mut red = reduced(&prep, &scene.spec, 4);
    let e = msg(red.step_with(StepInput::rig(&[0.0; 12])).unwrap_err());
    assert!(e.contains("rig pose") && e.contains("24"), "{e}");

    let mesh = romflex::mesh::generate::box_mesh([1.0, 1.0, 1.0], [1, 1, 1]).unwrap();
    let n = mesh.num_vertices();
    let b = || Body::builder(mesh.vertices.clone(), mesh.tets.clone()).unwrap();
    let e = msg(b().pin(&[n]).err().unwrap());
    assert!(
        e.contains("pins") && e.contains(&format!("vertex {n}")),
        "{e}"
    );
    let e = msg(b().build().err().unwrap());
    assert!(e.contains("materials"), "{e}");
    let bad = Material {
        youngs: -1.0,
        poisson: 0.3,
        density: 1e3,
    };
    let e = msg(b().material(bad).err().unwrap());
    assert!(e.contains("material"), "{e}");
    let e = msg(b()
        .rig(faer::Mat::zeros(n, 1), None, Leak::DiffusionTime(f64::NAN))
        .err()
        .unwrap());
    assert!(e.contains("leak_time"), "{e}");
    let e = msg(b()
        .material(Material {
            youngs: 1e4,
            poisson: 0.3,
            density: 1e3,
        })
        .unwrap()
        .rig(faer::Mat::zeros(n + 1, 1), None, Leak::Off)
        .unwrap()
        .build()
        .err()
        .unwrap());
    assert!(e.contains("rig weights"), "{e}");
}

#[test]
fn render_surface_points_follow_the_tets_they_sit_in() {
    use romflex::mesh::transfer::BarycentricMap;
    let mesh = romflex::mesh::generate::box_mesh([1.0, 0.5, 0.3], [6, 3, 2]).unwrap();
    let mut rng = common::Rng(7);
    let points: Vec<[f64; 3]> = (0..200)
        .map(|_| {
            [
                0.5 + 0.5 * rng.sym(),
                0.25 + 0.25 * rng.sym(),
                0.15 + 0.15 * rng.sym(),
            ]
        })
        .collect();
    let map = BarycentricMap::new(&mesh, &points).unwrap();
    assert_eq!(map.outside, 0);
    // An affine motion of the mesh moves every embedded point by the same map exactly.
    let a = common::rotation([1.0, 2.0, 0.5], 0.7) * 1.3;
    let moved = |p: [f64; 3]| -> [f64; 3] {
        let v = a * nalgebra::Vector3::from(p);
        [v[0] + 0.1, v[1] - 2.0, v[2] + 0.5]
    };
    let x: Vec<f64> = mesh.vertices.iter().flat_map(|&p| moved(p)).collect();
    for (got, p) in map.map_positions(&x).iter().zip(&points) {
        let want = moved(*p);
        assert!(
            (0..3).all(|d| (got[d] - want[d]).abs() < 1e-12),
            "{got:?} vs {want:?}"
        );
    }
}

#[test]
fn fast_cody_rig_files_give_their_render_surface() {
    let Some(dir) = common::shared_data("cd_fish") else {
        return;
    };
    let rig = romflex::rig::fast_cody::read_rig(&dir.join("skeleton_rig.json")).unwrap();
    assert_eq!((rig.vertices.len(), rig.faces.len()), (4739, 9474));
    // A closed surface: every edge is shared by exactly two triangles.
    let mut edges = std::collections::HashMap::new();
    for f in &rig.faces {
        for (a, b) in [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])] {
            *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
        }
    }
    assert!(edges.values().all(|&c| c == 2));
}

#[test]
fn rig_orthogonal_bases_satisfy_the_complementary_constraint() {
    let (_, prep) = rig_scene();
    let n3 = 3 * prep.mesh.num_vertices();
    let mut rng = common::Rng(3);
    let raw = romflex::subspace::DenseBasis {
        columns: faer::Mat::from_fn(n3, 6, |_, _| rng.sym()),
    };
    let b = prep.rig_orthogonal(raw).unwrap().columns;
    let m = prep.dof_mass().unwrap();
    // M-orthonormal ...
    for i in 0..6 {
        for j in 0..6 {
            let g: f64 = (0..n3).map(|r| m[r] * b[(r, i)] * b[(r, j)]).sum();
            assert!(
                (g - f64::from(u8::from(i == j))).abs() < 1e-10,
                "({i}, {j}) = {g}"
            );
        }
    }
    // ... and every column complementary to the rig: Jᵀ M D b = 0 (relative to |J|·|M D b|).
    let r = prep.rig.as_ref().unwrap();
    let j = r.rig.jacobian(&prep.mesh);
    for c in 0..6 {
        let mdb: Vec<f64> = (0..n3).map(|i| r.leak[i / 3] * m[i] * b[(i, c)]).collect();
        let jt = j.apply_transpose(&mdb);
        let jt_abs = {
            let abs: Vec<f64> = mdb.iter().map(|v| v.abs()).collect();
            let mut s = 0.0f64;
            for k in 0..j.dim() {
                let mut e = vec![0.0; j.dim()];
                e[k] = 1.0;
                let col = j.apply(&e);
                s = s.max(col.iter().zip(&abs).map(|(a, b)| a.abs() * b).sum());
            }
            s
        };
        let worst = jt.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        assert!(worst < 1e-12 * jt_abs, "column {c}: {worst} vs {jt_abs}");
    }
}
