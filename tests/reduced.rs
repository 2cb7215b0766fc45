//! The reduced local-global integrator against independent truths: with the full space as the
//! subspace and one cluster per tet it is the full-space ARAP integrator; otherwise its error
//! against the full-space run falls as modes and clusters grow, it is rotation equivariant,
//! thread-count independent, and stable under stress.

mod common;
use common::load;
use romflex::body::Body;
use romflex::cubature::Clusters;
use romflex::scene::reduced::{build_clusters, build_subspace};
use romflex::scene::{Scene, SubspaceKind};
use romflex::subspace::{DenseBasis, Subspace};
use std::path::Path;
use std::sync::Arc;

fn beam(cells: [usize; 3], extra: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.25, 0.25], cells = {cells:?} }}
[material]
model = "arap"
youngs = 2e4
poisson = 0.3
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
{extra}
"#
    )
}

/// Identity basis on the free DOFs: the subspace is the whole (pinned) space.
fn identity_basis(pinned: &[bool]) -> DenseBasis {
    let free: Vec<usize> = (0..pinned.len()).filter(|&v| !pinned[v]).collect();
    let mut cols = faer::Mat::<f64>::zeros(3 * pinned.len(), 3 * free.len());
    for (f, &v) in free.iter().enumerate() {
        for d in 0..3 {
            cols[(3 * v + d, 3 * f + d)] = 1.0;
        }
    }
    DenseBasis { columns: cols }
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

#[test]
fn full_space_as_subspace_reproduces_full_arap() {
    let (mut scene, prep) = load(&beam(
        [4, 2, 2],
        "[initial]\nangular_velocity = [0.0, 2.0, 1.0]\n[solve]\ndt = 0.02\n",
    ));
    scene.spec.solve.tol = 1e-14;
    scene.spec.solve.max_iters = 20000;
    let mut full = prep.full_space_sim(scene.spec.sim_config()).unwrap();
    full.config.newton_tol = 1e-13;
    let basis: Arc<dyn Subspace> = Arc::new(identity_basis(&prep.pinned));
    let clusters = Clusters::per_tet(prep.mesh.num_tets());
    let mut red = prep
        .reduced_sim(basis, &clusters, scene.spec.sim_config())
        .unwrap();
    let mut worst = 0.0f64;
    for step in 0..40 {
        full.step().unwrap();
        let stats = red.step().unwrap();
        assert!(stats.converged, "step {step}: {stats:?}");
        let u = full.displacement();
        let scale = u.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let err = max_abs_diff(&red.displacement(), &u) / scale;
        worst = worst.max(err);
        // The reduced energy formula is the per-tet ARAP energy here.
        let e_full = full.model.energy(&full.x).unwrap();
        let e_red = red.elastic_energy().unwrap();
        assert!(
            (e_full - e_red).abs() <= 1e-7 * e_full.abs().max(1e-300),
            "step {step}: energy {e_full} vs {e_red}"
        );
    }
    eprintln!("max relative displacement difference {worst:e}");
    assert!(worst <= 1e-8, "reduced vs full: {worst:e}");
}

fn sweep_scene(extra: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.2, 0.2], cells = [12, 3, 3] }}
[material]
model = "arap"
youngs = 5e6
poisson = 0.0
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
integrator = "reduced"
dt = 0.01
steps = 30
tol = 1e-10
max_iters = 200
{extra}
"#
    )
}

#[test]
fn error_falls_as_modes_and_clusters_grow() {
    let text = sweep_scene("[subspace]\nkind = \"skinning\"\nmodes = 4\n");
    let scene = Scene::from_str(&text, Path::new("sweep.toml")).unwrap();
    let by_modes =
        romflex::bench::sweep(&scene, &[], &[1, 3, 6], &[48], &Default::default(), |_| {}).unwrap();
    let by_clusters =
        romflex::bench::sweep(&scene, &[], &[6], &[3, 12, 48], &Default::default(), |_| {})
            .unwrap();
    for (what, report) in [("modes", &by_modes), ("clusters", &by_clusters)] {
        let errs: Vec<f64> = report.runs.iter().map(|r| r.max_rel_error).collect();
        eprintln!("{what}: {errs:?}");
        assert!(errs.iter().all(|e| e.is_finite() && *e > 0.0));
        for w in errs.windows(2) {
            assert!(w[1] < w[0], "error must fall as {what} grow: {errs:?}");
        }
        // About twice the 0.143 measured (2026-12-15) at 6 modes / 48 clusters against the
        // full-space run.
        assert!(errs[2] < 0.3, "{what}: {errs:?}");
    }
}

#[test]
fn displacement_and_pod_subspaces_run_and_converge_to_the_reference() {
    // Linear displacement modes cannot bend without spurious ARAP stretch at large deflection
    // (they lock, stiffening the beam), so they are checked where deflections are small.
    // Clusters as fine as the mesh for the linear modes: coarse clusters stiffen them (the
    // rotation variation inside a cluster counts as strain), which the skinning test covers.
    // POD is trained out of sample: on the same beam pushed at its tip and sagging sideways,
    // then tested on its sag under gravity, which neither training run contains.
    let dir = std::env::temp_dir().join(format!("romflex-pod-oos-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let training = [
        (
            "tip.toml",
            "gravity = [0.0, 0.0, 0.0]\n[[force]]\naxis = \"x\"\nabove = 1.0\ntotal = [0.0, 30.0, -60.0]",
        ),
        ("side.toml", "gravity = [0.0, -9.81, 3.0]"),
    ];
    for (name, extra) in training {
        // (Its [subspace] is never built: only its full-space run is read.)
        let text = sweep_scene(&format!(
            "{extra}\n[subspace]\nkind = \"skinning\"\nmodes = 4"
        ));
        std::fs::write(dir.join(name), text).unwrap();
    }
    let snapshots = format!(
        "snapshot_scenes = [{:?}, {:?}]",
        dir.join("tip.toml"),
        dir.join("side.toml")
    );
    for (kind, youngs, clusters, bound) in [
        // About three times what was measured on 2026-12-15 at 12 modes against the full-space
        // run (displacement 3.2e-4; POD out of sample 2.7e-2, in sample it was 2.9e-6).
        ("displacement", "5e8", 648, 1e-3),
        ("pod", "5e6", 648, 8e-2),
    ] {
        let sub = format!(
            "[subspace]\nkind = \"{kind}\"\nmodes = 4\n{}",
            if kind == "pod" {
                snapshots.as_str()
            } else {
                ""
            }
        );
        let text = sweep_scene(&sub).replace("youngs = 5e6", &format!("youngs = {youngs}"));
        let scene = Scene::from_str(&text, Path::new("sweep.toml")).unwrap();
        let report = romflex::bench::sweep(
            &scene,
            &[],
            &[4, 12],
            &[clusters],
            &Default::default(),
            |_| {},
        )
        .unwrap();
        let errs: Vec<f64> = report.runs.iter().map(|r| r.max_rel_error).collect();
        eprintln!("{kind}: {errs:?}");
        assert!(
            report.runs.iter().all(|r| !r.in_sample),
            "{kind}: out of sample"
        );
        assert!(errs[1] < errs[0], "{kind}: {errs:?}");
        assert!(
            errs[1] < bound,
            "{kind}: 12 modes should be close: {errs:?}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

fn rotate_flat(q: &nalgebra::Matrix3<f64>, v: &[f64]) -> Vec<f64> {
    v.chunks_exact(3)
        .flat_map(|p| {
            let r = q * nalgebra::Vector3::new(p[0], p[1], p[2]);
            [r[0], r[1], r[2]]
        })
        .collect()
}

#[test]
fn simulation_is_rotation_equivariant() {
    let text = beam(
        [6, 3, 2],
        "[initial]\nangular_velocity = [0.1, 0.2, 0.4]\n[solve]\nintegrator = \"reduced\"\ntol = 1e-12\nmax_iters = 300\n[subspace]\nkind = \"skinning\"\nmodes = 5\nclusters = 12\n",
    );
    let text = text.replace("youngs = 2e4", "youngs = 2e5");
    let (scene, prep) = load(&text);
    let q = common::rotation([0.3, -1.0, 0.6], 1.1);
    let mut rot = load(&text).1;
    rot.mesh.map_vertices(|p| {
        let r = q * nalgebra::Vector3::from(p);
        [r[0], r[1], r[2]]
    });
    rot.loads = rotate_flat(&q, &prep.loads);
    rot.velocity = rotate_flat(&q, &prep.velocity);
    let mut rot_spec = scene.spec.clone();
    let g = q * nalgebra::Vector3::from(scene.spec.solve.gravity);
    rot_spec.solve.gravity = [g[0], g[1], g[2]];

    // The modes' own equivariance (to eigensolver accuracy) is tested with the eigensolver;
    // here the same weights lift to the rotated mesh, so the integrator alone is under test.
    let sub = build_subspace(&prep, &scene.spec, SubspaceKind::Skinning, 5, None, None, 0).unwrap();
    let clusters = build_clusters(&prep, &sub, 12, 0).unwrap();
    let opts = romflex::subspace::ModeOptions {
        kind: romflex::subspace::ModeKind::Skinning,
        mass: romflex::sim::MassKind::Lumped,
        count: 5,
        pinned: Some(prep.pinned.clone()),
        rig: None,
    };
    let modes = romflex::subspace::compute_modes(&rot.mesh, &rot.materials, &opts).unwrap();
    let (features, f) = modes.cluster_features(rot.mesh.num_vertices());
    let volumes: Vec<f64> = (0..rot.mesh.num_tets())
        .map(|t| rot.mesh.signed_volume(t))
        .collect();
    let rot_clusters = romflex::cubature::cluster_tets(
        &rot.mesh,
        &volumes,
        &rot.materials.tet_stiffness(),
        &features,
        f,
        &romflex::cubature::KMeansOptions {
            count: 12,
            seed: 0,
            max_iters: 100,
        },
    )
    .unwrap();
    assert_eq!(
        clusters, rot_clusters,
        "clusters come from rotation-invariant features"
    );
    let weights = faer::Mat::<f64>::from_fn(prep.mesh.num_vertices(), 5, |i, j| {
        sub.basis.as_skinning().unwrap().vertex_weights(i)[j]
    });
    // In the rotated mesh's own centred, scaled frame, as eigenmode bases are built.
    let rot_basis: Arc<dyn Subspace> = Arc::new(romflex::subspace::SkinningBasis::normalized(
        rot.mesh.vertices.clone(),
        &weights,
    ));
    let run = |prep: &Body, spec: &romflex::scene::SceneSpec, basis: Arc<dyn Subspace>| {
        let mut sim = prep
            .reduced_sim(basis, &clusters, spec.sim_config())
            .unwrap();
        let mut frames = Vec::new();
        for _ in 0..25 {
            // Every iterate is equivariant, converged or not (so is the stopping test).
            sim.step().unwrap();
            frames.push(sim.positions());
        }
        frames
    };
    let f0 = run(&prep, &scene.spec, sub.basis.clone());
    let f1 = run(&rot, &rot_spec, rot_basis);
    let size = prep.mesh.diameter();
    let mut worst = 0.0f64;
    for (a, b) in f0.iter().zip(&f1) {
        let err = max_abs_diff(&rotate_flat(&q, a), b) / size;
        worst = worst.max(err);
    }
    eprintln!("rotation equivariance: {worst:e}");
    assert!(worst <= 1e-9, "rotated run differs by {worst:e}");
}

fn stress_scene(forcing: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.3, 0.3], cells = [8, 3, 3] }}
[material]
model = "arap"
youngs = 1e4
poisson = 0.0
density = 1000.0
[[material.region]]
box = {{ min = [0.5, -1.0, -1.0], max = [2.0, 1.0, 1.0] }}
youngs = 1e9
[initial]
angular_velocity = [0.0, 10.0, 3.0]
[solve]
integrator = "reduced"
dt = 0.041666666666666664
tol = 1e-10
max_iters = 100
{forcing}
[subspace]
kind = "skinning"
modes = 6
clusters = 20
"#
    )
}

#[test]
fn stress_long_spin_with_stiffness_contrast() {
    // Unforced: implicit Euler may only dissipate.
    let (scene, prep) = load(&stress_scene("gravity = [0.0, 0.0, 0.0]"));
    let sub = build_subspace(&prep, &scene.spec, SubspaceKind::Skinning, 6, None, None, 0).unwrap();
    let clusters = build_clusters(&prep, &sub, 20, 0).unwrap();
    let mut sim = prep
        .reduced_sim(sub.basis.clone(), &clusters, scene.spec.sim_config())
        .unwrap();
    let e0 = sim.total_energy().unwrap();
    assert!(e0 > 0.0);
    let mut e = e0;
    for step in 0..10_000 {
        sim.step().unwrap();
        let en = sim.total_energy().unwrap();
        assert!(en.is_finite(), "step {step}: energy {en}");
        assert!(
            en <= e + 1e-9 * e0,
            "energy grew at step {step}: {e} -> {en}"
        );
        e = en;
    }
    assert!(sim.coordinates().iter().all(|v| v.is_finite()));

    // Forced (gravity, pinned end). Gravity is conservative, so the total energy (kinetic +
    // elastic − gravity's work) may only fall too; and implicit Euler damps the spin out, so
    // the beam comes to rest at its sag: the final state is the minimizer of the static
    // energy, where one more step with zero velocity moves nothing.
    let (scene, prep) = load(&stress_scene(
        "gravity = [0.0, 0.0, -9.81]\n[[pin]]\naxis = \"x\"\nbelow = 0.0",
    ));
    let sub = build_subspace(&prep, &scene.spec, SubspaceKind::Skinning, 6, None, None, 0).unwrap();
    let clusters = build_clusters(&prep, &sub, 20, 0).unwrap();
    let mut sim = prep
        .reduced_sim(sub.basis.clone(), &clusters, scene.spec.sim_config())
        .unwrap();
    let (e0, k0) = (sim.total_energy().unwrap(), kinetic(&sim, &prep));
    let mut e = e0;
    for step in 0..10_000 {
        sim.step().unwrap();
        let en = sim.total_energy().unwrap();
        assert!(
            en.is_finite() && en <= e + 1e-9 * e0.abs(),
            "energy grew at step {step}: {e} -> {en}"
        );
        e = en;
    }
    let k = kinetic(&sim, &prep);
    assert!(
        k < 1e-12 * k0,
        "the spin must have died out: kinetic {k:e} of {k0:e}"
    );
    let u0 = sim.displacement();
    sim.set_velocity(&vec![0.0; u0.len()]).unwrap();
    sim.step().unwrap();
    let u1 = sim.displacement();
    let moved = u0
        .iter()
        .zip(&u1)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    let sag = u0.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(
        sag > 1e-3 && moved < 1e-9 * sag,
        "not at rest: moved {moved:e} of {sag:e}"
    );
}

/// ½ vᵀ M v of the full-resolution velocity (lumped mass).
fn kinetic(sim: &romflex::sim::ReducedSim, prep: &romflex::body::Body) -> f64 {
    let geom = romflex::fem::ElementGeometry::new(&prep.mesh).unwrap();
    let m = romflex::fem::mass::lumped_vertex_masses(&prep.mesh, &geom, &prep.materials.density());
    let v = sim.velocities();
    0.5 * v
        .chunks_exact(3)
        .zip(&m)
        .map(|(vi, mi)| mi * (vi[0] * vi[0] + vi[1] * vi[1] + vi[2] * vi[2]))
        .sum::<f64>()
}

#[test]
fn same_result_with_one_and_two_threads() {
    let text = beam(
        [16, 4, 4],
        "[initial]\nangular_velocity = [0.0, 1.0, 0.0]\n[solve]\nintegrator = \"reduced\"\n[subspace]\nkind = \"skinning\"\nmodes = 8\nclusters = 150\n",
    );
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let (scene, prep) = load(&text);
            let sub = build_subspace(&prep, &scene.spec, SubspaceKind::Skinning, 8, None, None, 0)
                .unwrap();
            let clusters = build_clusters(&prep, &sub, 150, 0).unwrap();
            let mut sim = prep
                .reduced_sim(sub.basis.clone(), &clusters, scene.spec.sim_config())
                .unwrap();
            assert!(sim.num_clusters() > 128, "two blocks of clusters");
            for _ in 0..30 {
                sim.step().unwrap();
            }
            (clusters, sim.coordinates().to_vec(), sim.positions())
        })
    };
    let (c1, z1, x1) = run(1);
    let (c2, z2, x2) = run(2);
    assert_eq!(c1, c2);
    assert_eq!(z1, z2, "reduced state differs between 1 and 2 threads");
    assert_eq!(x1, x2);
}

#[test]
fn reduced_scene_errors_are_clear() {
    let bad = [
        (
            "[solve]\nintegrator = \"reduced\"\n",
            "needs a [subspace] section",
        ),
        (
            "[solve]\nintegrator = \"reduced\"\n[subspace]\nkind = \"skinning\"\nmodes = 0\n",
            "subspace.modes",
        ),
        (
            "[solve]\nintegrator = \"reduced\"\nrayleigh_beta = 0.1\n[subspace]\nkind = \"skinning\"\nmodes = 2\n",
            "rayleigh_beta",
        ),
        (
            "[solve]\nintegrator = \"reduced\"\n[subspace]\nkind = \"skinning\"\nmodes = 2\nsnapshot_steps = 3\n",
            "snapshot_steps",
        ),
    ];
    for (extra, want) in bad {
        let err = Scene::from_str(&beam([4, 2, 2], extra), Path::new("bad.toml")).unwrap_err();
        assert!(err.to_string().contains(want), "{extra}: {err}");
    }
    let snh = beam(
        [4, 2, 2],
        "[solve]\nintegrator = \"reduced\"\n[subspace]\nkind = \"skinning\"\nmodes = 2\n",
    )
    .replace("\"arap\"", "\"corotational\"");
    let err = Scene::from_str(&snh, Path::new("bad.toml")).unwrap_err();
    assert!(err.to_string().contains("material.model"), "{err}");

    // More clusters than tets.
    let (scene, prep) = load(&beam([2, 1, 1], ""));
    let sub = build_subspace(&prep, &scene.spec, SubspaceKind::Skinning, 2, None, None, 0).unwrap();
    let err = build_clusters(&prep, &sub, 1000, 0).unwrap_err();
    assert!(err.to_string().contains("subspace.clusters"), "{err}");

    // A basis that moves pinned vertices.
    let free = DenseBasis {
        columns: faer::Mat::<f64>::identity(
            3 * prep.mesh.num_vertices(),
            3 * prep.mesh.num_vertices(),
        ),
    };
    let err = prep
        .reduced_sim(
            Arc::new(free),
            &Clusters::per_tet(prep.mesh.num_tets()),
            scene.spec.sim_config(),
        )
        .err()
        .expect("pinned vertices must be fixed by the basis");
    assert!(err.to_string().contains("pinned vertex"), "{err}");
}

#[test]
fn steps_stopped_at_the_iteration_cap_never_gain_energy() {
    // The Anderson safeguard tests the fixed-point residual, not the objective, so a step cut
    // off by max_iters could in principle end on an extrapolated iterate of higher energy.
    // This is a measured bound, not a proof: on the 10 rad/s spin with the 1e5 stiffness
    // contrast no step gains energy for caps from 2 to 8 iterations over 2000 steps (83 s),
    // most of them stopped at the cap (the safeguard keeps an extrapolated iterate only while
    // the residual falls).
    for cap in [2usize, 3, 5, 8] {
        let text = stress_scene("gravity = [0.0, 0.0, 0.0]")
            .replace("max_iters = 100", &format!("max_iters = {cap}"));
        let (scene, prep) = load(&text);
        let sub =
            build_subspace(&prep, &scene.spec, SubspaceKind::Skinning, 6, None, None, 0).unwrap();
        let clusters = build_clusters(&prep, &sub, 20, 0).unwrap();
        let mut sim = prep
            .reduced_sim(sub.basis.clone(), &clusters, scene.spec.sim_config())
            .unwrap();
        let e0 = sim.total_energy().unwrap();
        let (mut e, mut capped) = (e0, 0);
        for step in 0..2000 {
            capped += usize::from(!sim.step().unwrap().converged);
            let en = sim.total_energy().unwrap();
            assert!(
                en <= e + 1e-9 * e0,
                "cap {cap}, step {step}: energy {e} -> {en}"
            );
            e = en;
        }
        assert!(capped > 100, "cap {cap}: only {capped} steps reached it");
    }
}

/// A stiff block (E = 5e6 against h = 0.01 s) on which local-global converges at a rate near
/// 1: every step stops at a 30-iteration cap unconverged.
fn stiff_block(extra: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.22, 0.3], cells = [18, 4, 6] }}
[material]
model = "arap"
youngs = 5e6
poisson = 0.0
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
integrator = "reduced"
dt = 0.01
steps = 20
max_iters = 30
tol = 1e-8
{extra}
[subspace]
kind = "skinning"
modes = 16
clusters = 100
"#
    )
}

/// Runs `steps` reduced steps of the scene as `romflex simulate` builds it: the positions, the
/// steps that converged and the Newton iterations taken.
fn run_reduced(text: &str, steps: usize) -> (Vec<f64>, usize, usize) {
    let (scene, prep) = load(text);
    let (sim, _) = romflex::run::build_simulator(&scene, &prep).unwrap();
    let romflex::run::Simulator::Reduced(mut sim) = sim else {
        panic!("a reduced scene builds the reduced integrator")
    };
    let (mut converged, mut newton) = (0, 0);
    for _ in 0..steps {
        let stats = sim.step().unwrap();
        converged += usize::from(stats.converged);
        newton += stats.newton_iterations;
    }
    (sim.positions(), converged, newton)
}

/// The Newton finish (`newton_finish`, on by default) makes every step of the stiff block
/// converge within the 30-iteration cap, to the solution plain local-global reaches with 3,000
/// iterations a step (to 2.6e-7 of the sag after 20 steps); without it every step ends at the
/// cap, 4.3e-5 away. On the soft beam, where local-global converges by itself, it never starts and the
/// run is bit for bit the same.
#[test]
fn the_newton_finish_converges_stiff_steps_to_the_local_global_solution() {
    let steps = 20;
    let (finished, conv_f, newton) = run_reduced(&stiff_block(""), steps);
    let (capped, conv_c, _) = run_reduced(&stiff_block("newton_finish = false"), steps);
    let (exact, conv_e, _) = run_reduced(
        &stiff_block("newton_finish = false").replace("max_iters = 30", "max_iters = 3000"),
        steps,
    );
    assert_eq!((conv_f, conv_c, conv_e), (steps, 0, steps));
    assert!(newton >= steps, "{newton} Newton iterations");
    let rest = load(&stiff_block("")).1.mesh.vertices.concat();
    let sag = max_abs_diff(&exact, &rest);
    let (err_f, err_c) = (
        max_abs_diff(&finished, &exact) / sag,
        max_abs_diff(&capped, &exact) / sag,
    );
    // Measured 2.6e-7 (finished; both runs stop at the same relative tolerance, 1e-8 of each
    // step's change) and 4.3e-5 (capped).
    assert!(err_f < 1e-6, "finished: {err_f:e}");
    assert!(err_c > 1e-5, "capped: {err_c:e}");

    let soft = |flag: &str| {
        beam(
            [8, 2, 2],
            &format!(
                "[solve]\nintegrator = \"reduced\"\ndt = 0.01\nsteps = 30\nmax_iters = 30\n\
                 {flag}\n[subspace]\nkind = \"skinning\"\nmodes = 16\nclusters = 100"
            ),
        )
    };
    let (on, conv_on, newton_on) = run_reduced(&soft(""), 30);
    let (off, _, _) = run_reduced(&soft("newton_finish = false"), 30);
    assert_eq!((conv_on, newton_on), (30, 0));
    assert_eq!(on, off);
}
