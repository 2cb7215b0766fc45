//! Rigs and complementary dynamics: the rig played alone is exact, the secondary motion stays
//! rig-orthogonal, a rigid rig motion makes none, motion decays after the rig stops, and the
//! reduced integrator matches full-space complementary dynamics (exactly with the whole
//! complementary space, with falling error as modes and clusters grow).

mod common;
use common::load;
use faer::Mat;
use faer::linalg::solvers::DenseSolveCore;
use romflex::body::Body;
use romflex::cubature::Clusters;
use romflex::rig::transform_point;
use romflex::scene::{Scene, prepare};
use romflex::subspace::{DenseBasis, Subspace};
use std::path::Path;
use std::sync::Arc;

/// A bar with two bones: the left end still, the right end swung about `pivot` (y-axis
/// rotation keys) until t = 0.4, then held.
fn bar(cells: [usize; 3], rig_extra: &str, extra: &str) -> String {
    // Solve settings `extra` does not override.
    let defaults: String = ["steps = 40", "max_iters = 200", "tol = 1e-12"]
        .iter()
        .filter(|d| !extra.contains(d.split(' ').next().unwrap()))
        .map(|d| format!("{d}\n"))
        .collect();
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.25, 0.25], cells = {cells:?} }}
[material]
model = "arap"
youngs = 2e4
poisson = 0.0
density = 1000.0
[rig]
{rig_extra}
[[rig.bone]]
region = {{ min = [0.0, 0.0, 0.0], max = [0.2, 0.25, 0.25] }}
key = [{{ time = 0.0 }}]
[[rig.bone]]
region = {{ min = [0.8, 0.0, 0.0], max = [1.0, 0.25, 0.25] }}
pivot = [0.1, 0.125, 0.125]
key = [
  {{ time = 0.0 }},
  {{ time = 0.2, rotation = [0.0, -0.6, 0.0] }},
  {{ time = 0.4 }},
]
[solve]
dt = 0.01
gravity = [0.0, 0.0, 0.0]
{defaults}
{extra}
"#
    )
}

/// The scene's rig-orthogonal skinning subspace with `modes` modes.
fn skinning(
    prep: &Body,
    spec: &romflex::scene::SceneSpec,
    modes: usize,
) -> romflex::scene::reduced::BuiltSubspace {
    romflex::scene::reduced::build_subspace(
        prep,
        spec,
        romflex::scene::SubspaceKind::Skinning,
        modes,
        None,
        None,
        0,
    )
    .unwrap()
}

/// A coarse bar whose two bones follow the same keys `bone` (its `pivot` and `key` lines): the
/// rig moves it rigidly. No momentum leak (D = I), 40 steps solved to 1e-12.
fn rigid_rig_bar(bone: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.25, 0.25], cells = [8, 2, 2] }}
[material]
model = "arap"
youngs = 2e4
poisson = 0.0
density = 1000.0
[rig]
leak = false
[[rig.bone]]
region = {{ min = [0.0, 0.0, 0.0], max = [0.2, 0.25, 0.25] }}
{bone}
[[rig.bone]]
region = {{ min = [0.8, 0.0, 0.0], max = [1.0, 0.25, 0.25] }}
{bone}
[solve]
dt = 0.01
steps = 40
gravity = [0.0, 0.0, 0.0]
max_iters = 100
tol = 1e-12
integrator = "reduced"
[subspace]
kind = "skinning"
modes = 6
clusters = 20
"#
    )
}

/// Columns spanning {u : Cᵀu = 0}: the whole complementary space.
fn complement(c: &Mat<f64>) -> DenseBasis {
    let n = c.nrows();
    let ctc = c.transpose() * c;
    let inv = ctc.llt(faer::Side::Lower).unwrap().inverse();
    let proj = Mat::<f64>::identity(n, n) - c * &inv * c.transpose();
    let evd = proj.self_adjoint_eigen(faer::Side::Lower).unwrap();
    let s = evd.S();
    let keep: Vec<usize> = (0..n).filter(|&i| s[i] > 0.5).collect();
    let u = evd.U();
    DenseBasis {
        columns: Mat::from_fn(n, keep.len(), |i, j| u[(i, keep[j])]),
    }
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[test]
fn whole_complementary_space_reproduces_full_space_complementary_dynamics() {
    let (scene, prep) = load(&bar([8, 3, 3], "leak = true", ""));
    let mut full = prep.full_space_sim(scene.spec.sim_config()).unwrap();
    let basis = complement(full.rig_constraint().unwrap());
    let clusters = Clusters::per_tet(prep.mesh.num_tets());
    let mut red = prep
        .reduced_sim(Arc::new(basis), &clusters, scene.spec.sim_config())
        .unwrap();
    let mut worst = 0.0f64;
    let mut scale = 0.0f64;
    let mut newton_max = 0;
    for _ in 0..40 {
        let st = full.step().unwrap();
        // Newton on the constraint set converges quadratically (the constraint force is taken
        // out of the gradient before the KKT solve, so no cancellation floor).
        assert!(st.converged, "{st:?}");
        newton_max = newton_max.max(st.newton_iters);
        red.step().unwrap();
        let (a, b) = (full.secondary_displacement(), red.secondary_displacement());
        let d: Vec<f64> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
        worst = worst.max(norm(&d));
        scale = scale.max(norm(&a));
        let xf = &full.x;
        let xr = red.positions();
        let dx = xf
            .iter()
            .zip(&xr)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(dx < 1e-6, "positions differ by {dx}");
    }
    println!(
        "secondary motion up to {scale:.3e}, worst difference {worst:.3e}, Newton ≤ {newton_max}"
    );
    assert!(newton_max <= 8, "{newton_max} Newton iterations");
    assert!(
        scale > 1e-4,
        "the rig must excite secondary motion ({scale})"
    );
    assert!(worst <= 1e-8 * scale, "{worst} vs {scale}");
}

#[test]
fn rig_played_alone_is_exactly_the_rig() {
    let text = bar([8, 2, 2], "secondary = false", "");
    let scene = Scene::from_str(&text, Path::new("test.toml")).unwrap();
    let prep = prepare(&scene).unwrap();
    let rig = &prep.rig.as_ref().unwrap().rig;
    // Harmonic weights from one-hot regions: a partition of unity in [0, 1].
    for i in 0..prep.mesh.num_vertices() {
        let (a, b) = (rig.weights[(i, 0)], rig.weights[(i, 1)]);
        assert!((a + b - 1.0).abs() < 1e-10 && (-1e-12..=1.0 + 1e-12).contains(&a));
    }
    let (sim, sub) = romflex::run::build_simulator(&scene, &prep).unwrap();
    assert!(sub.is_none(), "a rig played alone builds no subspace");
    let mut sim = sim;
    for step in 1..=40 {
        sim.step(romflex::scene::SolveKind::Dynamic).unwrap();
        let t = step as f64 * 0.01;
        let pose = rig.animation.pose_at(t);
        let x = sim.positions();
        for (i, p) in prep.mesh.vertices.iter().enumerate() {
            // LBS by hand: Σ_k ω_ik T_k(X_i).
            let mut want = [0.0; 3];
            for (k, tk) in pose.iter().enumerate() {
                let q = transform_point(tk, *p);
                (0..3).for_each(|d| want[d] += rig.weights[(i, k)] * q[d]);
            }
            for d in 0..3 {
                assert!(
                    (x[3 * i + d] - want[d]).abs() < 1e-12,
                    "vertex {i} at step {step}"
                );
            }
        }
    }
}

/// ‖Cᵀu‖ / (‖C‖‖u‖) with C = D M J, dense.
fn orthogonality_defect(prep: &Body, u: &[f64]) -> f64 {
    let r = prep.rig.as_ref().unwrap();
    let j = r.rig.jacobian(&prep.mesh).to_dense();
    let geom = romflex::fem::ElementGeometry::new(&prep.mesh).unwrap();
    let m = romflex::fem::mass::lumped_vertex_masses(&prep.mesh, &geom, &prep.materials.density());
    let c = Mat::<f64>::from_fn(j.nrows(), j.ncols(), |i, k| {
        r.leak[i / 3] * m[i / 3] * j[(i, k)]
    });
    let uc = faer::ColRef::from_slice(u);
    let ctu = c.transpose() * uc;
    ctu.norm_l2() / (c.norm_l2() * norm(u))
}

#[test]
fn secondary_motion_stays_rig_orthogonal_at_every_frame() {
    for leak in ["leak = true", "leak = false"] {
        let text = bar(
            [10, 3, 3],
            leak,
            "integrator = \"reduced\"\n[subspace]\nkind = \"skinning\"\nmodes = 8\nclusters = 30",
        );
        let (scene, prep) = load(&text);
        let built = skinning(&prep, &scene.spec, 8);
        let clusters = romflex::scene::reduced::build_clusters(&prep, &built, 30, 0).unwrap();
        let mut red = prep
            .reduced_sim(built.basis, &clusters, scene.spec.sim_config())
            .unwrap();
        let mut full = prep.full_space_sim(scene.spec.sim_config()).unwrap();
        let mut worst = (0.0f64, 0.0f64);
        for _ in 0..40 {
            red.step().unwrap();
            full.step().unwrap();
            let (ur, uf) = (red.secondary_displacement(), full.secondary_displacement());
            assert!(norm(&ur) > 0.0 && norm(&uf) > 0.0);
            worst.0 = worst.0.max(orthogonality_defect(&prep, &ur));
            worst.1 = worst.1.max(orthogonality_defect(&prep, &uf));
        }
        println!("{leak}: reduced {:.2e}, full {:.2e}", worst.0, worst.1);
        assert!(worst.0 <= 1e-10 && worst.1 <= 1e-10, "{leak}: {worst:?}");
    }
}

#[test]
fn rigid_rig_motion_makes_no_secondary_motion() {
    // Both bones turn and move together: the rig motion is rigid, ARAP has no strain, and with
    // D = I no rig momentum reaches the secondary motion.
    let text = rigid_rig_bar(
        "pivot = [0.5, 0.1, 0.1]\nkey = [{ time = 0.0 }, { time = 0.3, rotation = [0.3, -1.2, 0.5], translation = [0.2, 0.0, -0.4] }]",
    );
    let (scene, prep) = load(&text);
    let (sim, _) = romflex::run::build_simulator(&scene, &prep).unwrap();
    let mut red = sim;
    let mut full = prep.full_space_sim(scene.spec.sim_config()).unwrap();
    let mut rig_scale = 0.0f64;
    let mut worst = (0.0f64, 0.0f64);
    for _ in 0..40 {
        red.step(romflex::scene::SolveKind::Dynamic).unwrap();
        full.step().unwrap();
        rig_scale = rig_scale.max(norm(&full.displacement()));
        worst.0 = worst.0.max(norm(&red.secondary_displacement()));
        worst.1 = worst.1.max(norm(&full.secondary_displacement()));
    }
    println!(
        "rig motion {rig_scale:.3e}, secondary: reduced {:.2e}, full {:.2e}",
        worst.0, worst.1
    );
    assert!(rig_scale > 0.1);
    assert!(
        worst.0 <= 1e-9 * rig_scale && worst.1 <= 1e-9 * rig_scale,
        "{worst:?}"
    );
}

#[test]
fn secondary_motion_decays_after_the_rig_stops() {
    // The rig swings until t = 0.4 and then holds still; mass damping lets the jiggle die out.
    let text = bar(
        [10, 3, 3],
        "leak = true",
        "integrator = \"reduced\"\nrayleigh_alpha = 2.0\nsteps = 300\n[subspace]\nkind = \"skinning\"\nmodes = 8\nclusters = 30",
    );
    let (scene, prep) = load(&text);
    let (mut sim, _) = romflex::run::build_simulator(&scene, &prep).unwrap();
    let mut speed = Vec::new();
    for _ in 0..300 {
        sim.step(romflex::scene::SolveKind::Dynamic).unwrap();
        speed.push(norm(&sim.velocities()));
    }
    let peak = |a: usize, b: usize| speed[a..b].iter().copied().fold(0.0f64, f64::max);
    let (moving, after, late) = (peak(0, 40), peak(45, 100), peak(250, 300));
    println!("peak speed: rig moving {moving:.3e}, just after {after:.3e}, late {late:.3e}");
    assert!(
        after > 1e-3 * moving,
        "the rig's stop must leave secondary motion"
    );
    assert!(
        late < 0.05 * after,
        "secondary motion must decay: {after} → {late}"
    );
}

#[test]
fn reduced_error_falls_as_modes_and_clusters_grow() {
    let text = bar(
        [12, 3, 3],
        "leak = false",
        "integrator = \"reduced\"\nsteps = 30\nmax_iters = 60\ntol = 1e-10\n[subspace]\nkind = \"skinning\"\nmodes = 4\nclusters = 20",
    );
    let scene = Scene::from_str(&text, Path::new("test.toml")).unwrap();
    let by_modes = romflex::bench::sweep(
        &scene,
        &[],
        &[2, 8, 32],
        &[400],
        &Default::default(),
        |_| {},
    )
    .unwrap();
    let by_clusters = romflex::bench::sweep(
        &scene,
        &[],
        &[16],
        &[4, 24, 400],
        &Default::default(),
        |_| {},
    )
    .unwrap();
    for report in [&by_modes, &by_clusters] {
        assert!(report.rigged);
        let errs: Vec<f64> = report.runs.iter().map(|r| r.trajectory_rel_error).collect();
        println!("errors {errs:?}");
        for r in &report.runs {
            // No trajectory in the subspace beats the frame-by-frame best approximation.
            assert!(
                r.projection_rel_error > 0.0
                    && r.trajectory_rel_error >= r.projection_rel_error * (1.0 - 1e-9),
                "{r:?}"
            );
        }
        assert!(errs.windows(2).all(|w| w[1] < w[0]), "{errs:?}");
    }
    // Absolute bounds at about twice what was measured on 2026-12-15 (32 modes / 400
    // clusters: 0.104; 16 modes / 400: 0.314) against the full-space reference.
    assert!(
        by_modes.runs[2].trajectory_rel_error < 0.2,
        "{:?}",
        by_modes.runs[2]
    );
    assert!(
        by_clusters.runs[2].trajectory_rel_error < 0.6,
        "{:?}",
        by_clusters.runs[2]
    );
}

/// A temporary directory with a box scene whose rig is a fast_cody JSON pair.
struct FastCodyFiles {
    dir: std::path::PathBuf,
}

impl FastCodyFiles {
    fn new(name: &str, rig: &str, anim: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("romflex-rig-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("rig.json"), rig).unwrap();
        std::fs::write(dir.join("anim.json"), anim).unwrap();
        std::fs::write(
            dir.join("scene.toml"),
            r#"
[mesh]
box = { size = [1.0, 0.25, 0.25], cells = [8, 2, 2] }
[material]
model = "arap"
youngs = 2e4
poisson = 0.0
density = 1000.0
[rig]
fast_cody = "rig.json"
animation = "anim.json"
leak = false
[solve]
steps = 3
gravity = [0.0, 0.0, 0.0]
"#,
        )
        .unwrap();
        FastCodyFiles { dir }
    }

    fn prepare(&self) -> romflex::Result<Body> {
        let scene = Scene::load(&self.dir.join("scene.toml"))?;
        prepare(&scene)
    }
}

impl Drop for FastCodyFiles {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

const ID: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,0]]";
const RIG_OK: &str = r#"{"rig_type": "surface", "pI": [-1, -1],
  "V": [[0,0,0],[0,0.25,0.25],[1,0,0],[1,0.25,0.25]],
  "W": [[1,0],[1,0],[0,1],[0,1]],
  "p0": [[[1,0,0,0],[0,1,0,0],[0,0,1,0]], [[1,0,0,0],[0,1,0,0],[0,0,1,0]]],
  "lengths": [1, 1]}"#;

#[test]
fn fast_cody_rig_drives_the_mesh() {
    let anim = format!(r#"{{"P": [[{ID},{ID}], [{ID},[[1,0,0,0],[0,1,0,0.1],[0,0,1,0]]]]}}"#);
    let files = FastCodyFiles::new("ok", RIG_OK, &anim);
    let prep = files.prepare().unwrap();
    let rig = &prep.rig.as_ref().unwrap().rig;
    // The corners carry the file's weights exactly; the interior is diffused in [0, 1].
    assert_eq!(rig.weights[(0, 0)], 1.0);
    assert_eq!(rig.weights[(0, 1)], 0.0);
    let pose = rig.animation.pose_at(0.01);
    assert!((pose[1][1][3] - 0.1).abs() < 1e-15 && pose[0][1][3] == 0.0);
    // Between frames: halfway.
    assert!((rig.animation.pose_at(0.005)[1][1][3] - 0.05).abs() < 1e-15);
}

#[test]
fn bad_rig_input_is_a_clear_error() {
    let anim2 = format!(r#"{{"P": [[{ID},{ID}]]}}"#);
    let cases: Vec<(&str, String, String, &str)> = vec![
        (
            "weights",
            RIG_OK.replace(
                r#""W": [[1,0],[1,0],[0,1],[0,1]]"#,
                r#""W": [[1,0],[1,0],[0,1]]"#,
            ),
            anim2.clone(),
            "one weight row per rig vertex",
        ),
        (
            "nan",
            RIG_OK.to_string(),
            format!(r#"{{"P": [[{ID},[[NaN,0,0,0],[0,1,0,0],[0,0,1,0]]]]}}"#),
            "anim.json: line 1",
        ),
        (
            "bones",
            RIG_OK.to_string(),
            format!(r#"{{"P": [[{ID},{ID}], [{ID}]]}}"#),
            "frame 1 has 1 bones, the rig 2",
        ),
        (
            "frames",
            RIG_OK.to_string(),
            r#"{"P": []}"#.into(),
            "`P` has no frame",
        ),
        (
            "singular",
            RIG_OK.to_string(),
            format!(r#"{{"P": [[{ID},[[0,0,0,0],[0,1,0,0],[0,0,1,0]]]]}}"#),
            "singular",
        ),
        (
            "json",
            "{\"V\": [[0,0,".into(),
            anim2.clone(),
            "rig.json: line 1",
        ),
    ];
    for (name, rig, anim, want) in cases {
        let files = FastCodyFiles::new(name, &rig, &anim);
        let err = files
            .prepare()
            .err()
            .unwrap_or_else(|| panic!("{name}: accepted"))
            .to_string();
        assert!(err.contains(want), "{name}: {err}");
    }
    // Weights that do not match the mesh, and scene-level mistakes.
    let (_, prep) = load(&bar([8, 2, 2], "", ""));
    let r = &prep.rig.as_ref().unwrap().rig;
    let short = Mat::<f64>::zeros(3, 2);
    let err = romflex::rig::Rig::new(&prep.mesh, short, r.animation.clone()).unwrap_err();
    assert!(err.to_string().contains("3 rows of weights"), "{err}");
    let pinned = format!(
        "{}[[pin]]\naxis = \"x\"\nbelow = 0.0\n",
        bar([8, 2, 2], "", "")
    );
    let bad_dt = bar([8, 2, 2], "frame_dt = -1.0", "");
    let consistent = bar([8, 2, 2], "", "mass = \"consistent\"");
    for (text, want) in [
        (pinned, "pins are not supported"),
        (bad_dt, "rig.frame_dt"),
        (consistent, "solve.mass"),
    ] {
        let err = Scene::from_str(&text, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains(want), "{err}");
    }
    let nan_key = bar([8, 2, 2], "", "")
        .replace("rotation = [0.0, -0.6, 0.0]", "rotation = [nan, -0.6, 0.0]");
    let err = Scene::from_str(&nan_key, Path::new("t.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("rig.bone[1].key[1].rotation"), "{err}");
    let lonely = bar([8, 2, 2], "fast_cody = \"rig.json\"", "");
    let err = Scene::from_str(&lonely, Path::new("t.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("go together"), "{err}");
    let neural = bar(
        [8, 2, 2],
        "",
        "integrator = \"reduced\"\n[subspace]\nkind = \"neural\"\nmodel = \"f.json\"",
    );
    let err = Scene::from_str(&neural, Path::new("t.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("rig-orthogonal eigenmodes"), "{err}");
}

#[test]
fn rig_orthogonal_displacement_modes_carry_the_secondary_motion() {
    // kind = "displacement" with a rig: K u = λ M u on Jᵀ M D u = 0, so the reduced secondary
    // motion stays complementary to the rig, step after step.
    let text = bar(
        [8, 2, 2],
        "",
        "integrator = \"reduced\"\n[subspace]\nkind = \"displacement\"\nmodes = 6\nclusters = 10",
    );
    let scene = Scene::from_str(&text, Path::new("t.toml")).unwrap();
    let prep = prepare(&scene).unwrap();
    let (mut sim, _) = romflex::run::build_simulator(&scene, &prep).unwrap();
    for _ in 0..20 {
        let st = sim.step(romflex::scene::SolveKind::Dynamic).unwrap();
        assert!(st.converged, "{st:?}");
    }
    let u = sim.secondary_displacement();
    assert!(norm(&u) > 1e-4, "the bar lags the rig");
    assert!(orthogonality_defect(&prep, &u) <= 1e-10);
}

#[test]
fn cd_fish_rig_and_swim_animation() {
    let (Some(_), Some(_)) = (
        common::shared_data("cd_fish/skeleton_rig.json"),
        common::shared_data("cd_fish/swim.json"),
    ) else {
        return;
    };
    let scene =
        Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("data/bench_fish_rig.toml"))
            .unwrap();
    let prep = prepare(&scene).unwrap();
    let rig = &prep.rig.as_ref().unwrap().rig;
    assert_eq!((rig.weights.nrows(), rig.weights.ncols()), (10000, 2));
    // Weights in [0, 1] (fast_cody's normalization); swim frame 0 is the rest pose.
    assert!(
        rig.weights
            .col_iter()
            .all(|c| c.iter().all(|w| (0.0..=1.0).contains(w)))
    );
    let p0 = romflex::rig::pose_to_coordinates(&rig.animation.pose_at(0.0));
    assert!(
        p0.iter().all(|v| v.abs() < 1e-6),
        "frame 0 is the rest pose"
    );
    let (mut sim, sub) = romflex::run::build_simulator(&scene, &prep).unwrap();
    assert_eq!(sub.unwrap().dim, 192);
    for _ in 0..20 {
        let st = sim.step(romflex::scene::SolveKind::Dynamic).unwrap();
        assert!(st.converged, "{st:?}");
    }
    let u = sim.secondary_displacement();
    assert!(u.iter().all(|v| v.is_finite()) && norm(&u) > 0.0);
    let defect = orthogonality_defect(&prep, &u);
    assert!(defect <= 1e-10, "{defect}");
}

#[test]
fn nearest_vertices_match_brute_force() {
    let mut rng = common::Rng(7);
    let points: Vec<[f64; 3]> = (0..500)
        .map(|_| [rng.sym(), rng.sym(), rng.sym()])
        .collect();
    let mut queries: Vec<[f64; 3]> = (0..300)
        .map(|_| [rng.sym(), rng.sym(), rng.sym()])
        .collect();
    queries.extend(points.iter().take(50).copied()); // exact hits
    let got = romflex::rig::fast_cody::nearest_vertices(&points, &queries);
    for (q, &g) in queries.iter().zip(&got) {
        let d = |p: &[f64; 3]| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>();
        let best = points.iter().map(d).fold(f64::INFINITY, f64::min);
        assert_eq!(d(&points[g]), best);
    }
}

/// The scene moved by `offset` and measured in units `units` times smaller (lengths × units,
/// E / units, ρ / units³: the same physics), built from the same prepared rig.
fn moved_and_rescaled(prep: &Body, offset: [f64; 3], units: f64) -> Body {
    use romflex::rig::{Affine, compose};
    let mut out = prepare(
        &Scene::from_str(&bar([10, 3, 3], "leak = true", ""), Path::new("t.toml")).unwrap(),
    )
    .unwrap();
    let map = |p: [f64; 3]| -> [f64; 3] { std::array::from_fn(|d| (p[d] + offset[d]) * units) };
    out.mesh.vertices = prep.mesh.vertices.iter().map(|&p| map(p)).collect();
    for (m, m0) in out
        .materials
        .materials
        .iter_mut()
        .zip(&prep.materials.materials)
    {
        m.youngs = m0.youngs / units;
        m.density = m0.density / units.powi(3);
    }
    let rig = out.rig.as_mut().unwrap();
    let src = prep.rig.as_ref().unwrap();
    rig.rig.weights = src.rig.weights.clone();
    rig.leak = src.leak.clone();
    // T' = S T S⁻¹ with S(x) = units (x + offset).
    let s: Affine = std::array::from_fn(|r| {
        let mut row = [0.0; 4];
        row[r] = units;
        row[3] = units * offset[r];
        row
    });
    let s_inv = romflex::rig::invert(&s).unwrap();
    for (track, t0) in rig
        .rig
        .animation
        .tracks
        .iter_mut()
        .zip(&src.rig.animation.tracks)
    {
        track.pivot = map(t0.pivot);
        track.poses = t0
            .poses
            .iter()
            .map(|p| compose(&s, &compose(p, &s_inv)))
            .collect();
    }
    out
}

#[test]
fn motion_does_not_depend_on_where_the_scene_sits_or_its_units() {
    // Skinning bases act on centred, scaled coordinates and the rig constraint is built in
    // them, so moving the scene by 1e3 and measuring it in centimetres changes nothing but the
    // units of the answer (before, raw [X; 1] and absolute rank cut-offs made both depend on
    // where the mesh sat).
    let reduced = bar(
        [10, 3, 3],
        "leak = true",
        "integrator = \"reduced\"\nsteps = 30\n[subspace]\nkind = \"skinning\"\nmodes = 6\nclusters = 30",
    );
    let scene = Scene::from_str(&reduced, Path::new("t.toml")).unwrap();
    let spec = &scene.spec;
    let base = prepare(&scene).unwrap();
    let built = skinning(&base, spec, 6);
    let clusters = romflex::scene::reduced::build_clusters(&base, &built, 30, 0).unwrap();
    let run = |prep: &Body, units: f64| -> (Vec<f64>, Vec<f64>) {
        let b = skinning(prep, spec, 6);
        let mut red = prep
            .reduced_sim(b.basis.clone(), &clusters, spec.sim_config())
            .unwrap();
        let mut full = prep.full_space_sim(spec.sim_config()).unwrap();
        let (mut ur, mut uf) = (Vec::new(), Vec::new());
        for _ in 0..spec.solve.steps {
            assert!(red.step().unwrap().converged);
            assert!(full.step().unwrap().converged);
            ur.extend(red.secondary_displacement().iter().map(|v| v / units));
            uf.extend(full.secondary_displacement().iter().map(|v| v / units));
        }
        (ur, uf)
    };
    let (ur0, uf0) = run(&base, 1.0);
    for (offset, units) in [
        ([1e3, -2e3, 5e2], 1.0),
        ([0.0; 3], 100.0),
        ([1e3, 1e3, -1e3], 100.0),
    ] {
        let moved = moved_and_rescaled(&base, offset, units);
        let (ur, uf) = run(&moved, units);
        let rel = |a: &[f64], b: &[f64]| {
            let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
            norm(&d) / norm(b)
        };
        let (er, ef) = (rel(&ur, &ur0), rel(&uf, &uf0));
        println!("offset {offset:?}, units {units}: reduced {er:.1e}, full {ef:.1e}");
        assert!(norm(&ur0) > 1e-3 && norm(&uf0) > 1e-3, "the bar must move");
        // The reduced state is z (offset-free), so 1e-9 holds everywhere. The full-space
        // state is absolute positions: 2e3 away from the origin their roundoff (ε·|x|) and so
        // Newton's roundoff floor grow 2e3-fold, which costs it three digits (measured 1.2e-9
        // with an offset, 8e-15 for units alone).
        let full_bound = if offset == [0.0; 3] { 1e-12 } else { 1e-8 };
        assert!(
            er < 1e-9 && ef < full_bound,
            "reduced {er:.1e}, full {ef:.1e}"
        );
    }
}

#[test]
fn keys_turn_about_their_pivot_between_keys() {
    // A bone turned by 1.2 rad about a pivot far from the origin: between its keys the pivot
    // stays put and every point keeps its distance to it (a blend of the translations instead
    // would move the pivot by ≈ |pivot| θ²/8 = 0.18 m midway).
    use romflex::rig::animation::{Animation, Track, pivot_rotation};
    let pivot = [3.0, -4.0, 0.5];
    let track = Track {
        times: vec![0.0, 1.0],
        poses: vec![
            pivot_rotation([0.0; 3], [0.0; 3], pivot),
            pivot_rotation([0.0, 0.0, 1.2], [0.0; 3], pivot),
        ],
        pivot,
    };
    let anim = Animation::new(vec![track], false).unwrap();
    let x = [4.0, -4.0, 1.0];
    let r0: f64 = (0..3)
        .map(|d| (x[d] - pivot[d]).powi(2))
        .sum::<f64>()
        .sqrt();
    for s in [0.1, 0.25, 0.5, 0.9] {
        let t = anim.pose_at(s)[0];
        let moved_pivot = transform_point(&t, pivot);
        let y = transform_point(&t, x);
        let r: f64 = (0..3)
            .map(|d| (y[d] - pivot[d]).powi(2))
            .sum::<f64>()
            .sqrt();
        let drift: f64 = (0..3)
            .map(|d| (moved_pivot[d] - pivot[d]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(drift < 1e-12, "pivot moved by {drift:e} at s = {s}");
        assert!(
            (r - r0).abs() < 1e-12,
            "distance {r} instead of {r0} at s = {s}"
        );
        // The angle turned is the slerp's: s · 1.2 rad.
        let angle = (y[1] - pivot[1]).atan2(y[0] - pivot[0]);
        assert!((angle - 1.2 * s).abs() < 1e-12, "angle {angle} at s = {s}");
    }
}

#[test]
fn a_moving_rig_gives_the_body_its_velocity_at_the_start() {
    // A rig translating at constant speed from t = 0: the body moves with it from the first
    // step on, with no secondary motion (ṗ(0) from the animation, not 0: before, the first step
    // took an impulse that set the body jiggling).
    let text =
        rigid_rig_bar("key = [{ time = 0.0 }, { time = 1.0, translation = [0.5, 0.0, 0.0] }]");
    let (scene, prep) = load(&text);
    let mut full = prep.full_space_sim(scene.spec.sim_config()).unwrap();
    let built = skinning(&prep, &scene.spec, 6);
    let cl = romflex::scene::reduced::build_clusters(&prep, &built, 20, 0).unwrap();
    let mut red = prep
        .reduced_sim(built.basis.clone(), &cl, scene.spec.sim_config())
        .unwrap();
    for _ in 0..20 {
        full.step().unwrap();
        red.step().unwrap();
        for u in [full.secondary_displacement(), red.secondary_displacement()] {
            let peak = u.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            assert!(
                peak < 1e-9,
                "secondary motion {peak:e} under a uniform translation"
            );
        }
    }
    let v = red.velocities();
    assert!((v[0] - 0.5).abs() < 1e-9, "body velocity {}", v[0]);
}

#[test]
fn error_budget_bounds_the_error_and_isolates_each_cause() {
    // bench's budget: galerkin (exact per-tet integration, tight solve), cubature (clusters
    // against that) and convergence (the configured tolerance against a tight solve). Each is a
    // difference of two runs, so their sum bounds the trajectory error (triangle inequality);
    // with one cluster per tet the cubature part vanishes, and a loose tolerance shows up in
    // the convergence part alone.
    let text = bar(
        [10, 3, 3],
        "leak = true",
        "integrator = \"reduced\"\nsteps = 30\n[subspace]\nkind = \"skinning\"\nmodes = 4\nclusters = 10",
    );
    let tets = 6 * 10 * 3 * 3;
    let sweep = |tol: &str| {
        let scene =
            Scene::from_str(&text.replace("tol = 1e-12", tol), Path::new("t.toml")).unwrap();
        let options = romflex::bench::SweepOptions {
            reference: None,
            budget: true,
            crom_model: None,
            ..Default::default()
        };
        romflex::bench::sweep(&scene, &[], &[4], &[10, tets], &options, |_| {}).unwrap()
    };
    let tight = sweep("tol = 1e-12");
    for r in &tight.runs {
        let b = r.budget.as_ref().unwrap();
        println!("{r:?}");
        let parts = b.galerkin_rel_error + b.cubature_rel_error + b.convergence_rel_error;
        assert!(r.trajectory_rel_error <= parts * (1.0 + 1e-9), "{r:?}");
        assert!(
            b.galerkin_rel_error >= r.projection_rel_error * (1.0 - 1e-9),
            "{r:?}"
        );
        assert!(
            b.convergence_rel_error < 1e-8,
            "tol 1e-12 is converged: {r:?}"
        );
        assert_eq!(
            r.unconverged_steps + b.galerkin_unconverged_steps,
            0,
            "{r:?}"
        );
    }
    let (coarse, per_tet) = (&tight.runs[0], &tight.runs[1]);
    assert_eq!(per_tet.clusters_used, tets);
    let (bc, bp) = (
        coarse.budget.as_ref().unwrap(),
        per_tet.budget.as_ref().unwrap(),
    );
    assert!(bp.cubature_rel_error < 1e-8, "{bp:?}");
    assert!(
        bc.cubature_rel_error > 1e3 * bp.cubature_rel_error,
        "{bc:?}"
    );
    // The Galerkin error is the subspace's: the same for both cluster counts.
    assert_eq!(bc.galerkin_rel_error, bp.galerkin_rel_error);
    // A loose tolerance costs convergence error, and barely changes the rest (the reference's
    // Newton solve is loosened too, which moves the other parts by ~1e-5 of themselves).
    let loose = sweep("tol = 1e-3");
    let bl = loose.runs[0].budget.as_ref().unwrap();
    assert!(
        bl.convergence_rel_error > 1e3 * bc.convergence_rel_error,
        "{bl:?}"
    );
    assert!(
        (bl.cubature_rel_error - bc.cubature_rel_error).abs() < 1e-4 * bc.cubature_rel_error,
        "{bl:?} vs {bc:?}"
    );
}

#[test]
fn leak_time_sets_the_diffusion_of_the_momentum_leak() {
    // leak_time is the diffusion time itself: (leak_length × diameter)² reproduces the default
    // D exactly, a shorter time makes the surface layer where D < 1 thinner (D changes, larger
    // on average), and a non-positive time is refused naming the parameter.
    let base = bar([10, 3, 3], "leak = true", "");
    let default = prepare(&Scene::from_str(&base, Path::new("t.toml")).unwrap()).unwrap();
    let diameter = default.mesh.diameter();
    let with = |time: f64| {
        let text = bar(
            [10, 3, 3],
            &format!("leak = true\nleak_time = {time:e}"),
            "",
        );
        prepare(&Scene::from_str(&text, Path::new("t.toml")).unwrap()).map(|p| p.rig.unwrap().leak)
    };
    let d0 = &default.rig.as_ref().unwrap().leak;
    assert_eq!(&with((0.05 * diameter).powi(2)).unwrap(), d0);
    let mean = |d: &[f64]| d.iter().sum::<f64>() / d.len() as f64;
    let thin = with(1e-4 * diameter * diameter).unwrap();
    let change = thin
        .iter()
        .zip(d0)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(
        change > 1e-2 && mean(&thin) > mean(d0),
        "{change} {} {}",
        mean(&thin),
        mean(d0)
    );
    let err = Scene::from_str(
        &bar([10, 3, 3], "leak = true\nleak_time = -1.0", ""),
        Path::new("t.toml"),
    )
    .unwrap_err();
    assert!(err.to_string().contains("leak_time"), "{err}");
}

#[test]
fn quadruped_scene_runs_with_its_five_bones() {
    // The second rig of the benchmarks (data/quadruped, generated mesh: no shared data): five
    // bones, thin legs, every reduced step converged and rig-orthogonal.
    let mut scene =
        Scene::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("data/quadruped/trot.toml"))
            .unwrap();
    // Skinning modes: the scene's own POD would first run its four exercises in full space
    // (tests/vibration_modes.rs measures that subspace).
    let sub = scene.spec.subspace.as_mut().unwrap();
    (sub.kind, sub.modes) = (
        romflex::scene::SubspaceKind::Skinning,
        romflex::scene::ModeCount::Count(16),
    );
    let prep = prepare(&scene).unwrap();
    assert_eq!(prep.rig.as_ref().unwrap().rig.num_bones(), 5);
    assert_eq!(
        (prep.mesh.num_vertices(), prep.mesh.num_tets()),
        (1443, 5568)
    );
    let (mut sim, _) = romflex::run::build_simulator(&scene, &prep).unwrap();
    for _ in 0..30 {
        let st = sim.step(romflex::scene::SolveKind::Dynamic).unwrap();
        assert!(st.converged, "{st:?}");
    }
    let u = sim.secondary_displacement();
    assert!(norm(&u) > 1e-3, "the legs lag the rig");
    assert!(orthogonality_defect(&prep, &u) <= 1e-10);
    // Its exercise scenes are POD's training runs: same mesh and rig.
    for ex in [
        "exercise_1.toml",
        "exercise_2.toml",
        "exercise_3.toml",
        "exercise_4.toml",
    ] {
        let other = prepare(
            &Scene::load(
                &Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("data/quadruped")
                    .join(ex),
            )
            .unwrap(),
        )
        .unwrap();
        assert_eq!(
            other.rig.unwrap().rig.weights,
            prep.rig.as_ref().unwrap().rig.weights
        );
    }
}
