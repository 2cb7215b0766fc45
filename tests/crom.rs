//! CROM's decoder and latent dynamics without training, against independent truths: the
//! decoder's ∂g/∂q against central differences, the Gauss–Newton projection recovering a known
//! latent, the latent step with the identity "decoder" against full-space implicit Euler (a
//! separate Newton solver), with a linear decoder against the reduced local-global integrator
//! (the LiCROM/eigenmode run), and bad model files.

mod common;
use common::{Rng, load, random_layers};
use romflex::body::Body;
use romflex::crom::{
    LatentDecoder, LatentSim, LinearDecoder, NeuralDecoder, ProjectionOptions, project,
};
use romflex::cubature::Clusters;
use romflex::sim::{MassKind, SimConfig};
use romflex::subspace::modes::ModeKind;
use romflex_training::{Activation, CromEncoder, CromWeights, DecodeScratch, DenseLayer};
use std::sync::Arc;

fn beam(cells: [usize; 3], model: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.25, 0.25], cells = {cells:?} }}
[material]
model = "{model}"
youngs = 2e4
poisson = 0.3
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
dt = 0.02
gravity = [0.0, 0.0, -9.81]
"#
    )
}

/// A random decoder (3 + r) → 24 → 24 → 3.
fn random_crom(r: usize, activation: Activation, seed: u64) -> CromWeights {
    let mut rng = Rng(seed);
    CromWeights {
        latent: r,
        activation,
        center: [0.5, 0.1, 0.1],
        scale: 2.0,
        displacement_scale: 0.1,
        decoder: random_layers(&[3 + r, 24, 24, 3], &mut rng),
        encoder: None,
        frame: None,
    }
}

fn config(dt: f64) -> SimConfig {
    SimConfig {
        dt,
        gravity: [0.0, 0.0, -9.81],
        mass: MassKind::Lumped,
        newton_tol: 1e-14,
        max_newton_iters: 60,
        ..SimConfig::default()
    }
}

fn latent_sim(body: &Body, decoder: Arc<dyn LatentDecoder>, config: SimConfig) -> LatentSim {
    common::every_tet_latent_sim(body, decoder, config)
}

fn relative_difference(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

#[test]
fn decoder_jacobian_matches_central_differences() {
    for activation in [Activation::Elu, Activation::Siren { omega0: 3.0 }] {
        let r = 5;
        let w = random_crom(r, activation, 7);
        let mut rng = Rng(11);
        let mut scratch = DecodeScratch::default();
        let mut worst = 0.0f64;
        for _ in 0..20 {
            let x = [rng.sym(), 0.3 * rng.sym(), 0.2 * rng.sym()];
            let q: Vec<f64> = (0..r).map(|_| rng.sym()).collect();
            let mut jac = vec![0.0; 3 * r];
            let u = w.decode(x, &q, Some(&mut jac), &mut scratch);
            // The value with tangents equals the plain value.
            assert_eq!(u, w.decode(x, &q, None, &mut scratch));
            let eps = 1e-6;
            for k in 0..r {
                let mut qp = q.clone();
                let mut qm = q.clone();
                qp[k] += eps;
                qm[k] -= eps;
                let up = w.decode(x, &qp, None, &mut scratch);
                let um = w.decode(x, &qm, None, &mut scratch);
                for c in 0..3 {
                    let fd = (up[c] - um[c]) / (2.0 * eps);
                    let scale = jac.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    worst = worst.max((fd - jac[c * r + k]).abs() / scale);
                }
            }
        }
        eprintln!("{activation:?}: worst relative ∂g/∂q error {worst:e}");
        // Central differences at 1e-6 in f64: truncation ~1e-12, roundoff ~1e-10.
        assert!(worst < 1e-8, "{activation:?}: {worst:e}");
    }
}

#[test]
fn gauss_newton_projection_recovers_a_known_latent() {
    let (_, body) = load(&beam([6, 2, 2], "arap"));
    let r = 4;
    let decoder = NeuralDecoder::new(
        random_crom(r, Activation::Elu, 3),
        body.mesh.vertices.clone(),
        None,
    )
    .unwrap();
    let n = body.mesh.num_vertices();
    let vertices: Vec<usize> = (0..n).step_by(3).collect();
    let weights = vec![1.0; vertices.len()];
    let q_true = [0.4, -0.3, 0.2, 0.6];
    let mut scratch = DecodeScratch::default();
    let targets: Vec<[f64; 3]> = vertices
        .iter()
        .map(|&v| decoder.displacement(v, &q_true, None, &mut scratch))
        .collect();
    // A start 0.3 away in every latent (Gauss–Newton converges locally; a random network is
    // not convex in q).
    let q0: Vec<f64> = q_true.iter().map(|q| q - 0.3).collect();
    let p = project(
        &decoder,
        &vertices,
        &weights,
        &targets,
        &q0,
        ProjectionOptions::default(),
    )
    .unwrap();
    let err =
        p.q.iter()
            .zip(&q_true)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    eprintln!(
        "recovered q within {err:e} in {} iterations, residual {:e}",
        p.iterations, p.relative_residual
    );
    assert!(p.converged && p.iterations <= 10, "{p:?}");
    assert!(err < 1e-7, "{err:e}");
    assert!(p.relative_residual < 1e-9, "{p:?}");
    // A mismatched start is a clear error, not a panic.
    let e = project(
        &decoder,
        &vertices,
        &weights,
        &targets,
        &[0.0; 3],
        ProjectionOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("r = 4"), "{e}");
}

/// Identity basis on the free DOFs (pinned rows zero): the whole pinned space as a "decoder".
fn identity_decoder(pinned: &[bool]) -> LinearDecoder {
    let free: Vec<usize> = (0..pinned.len()).filter(|&v| !pinned[v]).collect();
    let mut cols = faer::Mat::<f64>::zeros(3 * pinned.len(), 3 * free.len());
    for (f, &v) in free.iter().enumerate() {
        for d in 0..3 {
            cols[(3 * v + d, 3 * f + d)] = 1.0;
        }
    }
    LinearDecoder::new(cols).unwrap()
}

#[test]
fn latent_step_with_the_identity_decoder_is_full_space_implicit_euler() {
    for model in ["arap", "stable-neo-hookean"] {
        let (_, body) = load(&beam([4, 2, 2], model));
        let cfg = config(0.02);
        let mut full = body.full_space_sim(cfg).unwrap();
        let mut latent = latent_sim(&body, Arc::new(identity_decoder(&body.pinned)), cfg);
        let mut worst = 0.0f64;
        for step in 0..30 {
            assert!(full.step().unwrap().converged, "{model} full step {step}");
            let stats = latent.step().unwrap();
            assert!(stats.converged, "{model} step {step}: {stats:?}");
            worst = worst.max(relative_difference(
                &latent.displacement(),
                &full.displacement(),
            ));
        }
        eprintln!("{model}: latent vs full space, max relative difference {worst:e}");
        assert!(worst < 1e-7, "{model}: {worst:e}");
    }
}

#[test]
fn linear_decoder_latent_dynamics_equal_the_reduced_run() {
    let (_, body) = load(&beam([8, 2, 2], "arap"));
    let mut cfg = config(0.02);
    cfg.max_newton_iters = 20000;
    let sub = body
        .eigenmodes(ModeKind::Skinning, 4, MassKind::Lumped, None)
        .unwrap();
    let nt = body.mesh.num_tets();
    let mut reduced = body
        .reduced_sim(sub.basis.clone(), &Clusters::per_tet(nt), cfg)
        .unwrap();
    let mut latent = latent_sim(
        &body,
        Arc::new(LinearDecoder::new(sub.basis.to_dense()).unwrap()),
        config(0.02),
    );
    let mut worst = 0.0f64;
    for step in 0..40 {
        assert!(reduced.step().unwrap().converged, "reduced step {step}");
        let stats = latent.step().unwrap();
        assert!(
            stats.converged && stats.iterations <= 10,
            "step {step}: {stats:?}"
        );
        worst = worst.max(relative_difference(
            &latent.displacement(),
            &reduced.displacement(),
        ));
    }
    eprintln!("latent (linear decoder) vs reduced local-global: {worst:e}");
    assert!(worst < 1e-7, "{worst:e}");
}

#[test]
fn bad_crom_model_files_are_named_errors() {
    let dir = std::env::temp_dir().join(format!("romflex-crom-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = random_crom(3, Activation::Elu, 1);
    let path = dir.join("model.json");
    good.save(&path).unwrap();
    assert_eq!(CromWeights::load(&path).unwrap(), good);
    // Truncated JSON: the file and the line.
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, &text[..text.len() / 2]).unwrap();
    let e = CromWeights::load(&path).unwrap_err().to_string();
    assert!(e.contains("model.json") && e.contains("line 1"), "{e}");
    // A decoder that does not take 3 + r inputs.
    let mut bad = good.clone();
    bad.latent = 4;
    bad.save(&path).unwrap();
    let e = CromWeights::load(&path).unwrap_err().to_string();
    assert!(
        e.contains("decoder") && e.contains("layer 0 takes 6 inputs"),
        "{e}"
    );
    // An encoder giving another latent size than the decoder takes.
    let mut bad = good.clone();
    let mut rng = Rng(5);
    bad.encoder = Some(CromEncoder {
        point_layers: random_layers(&[6, 8], &mut rng),
        head_layers: random_layers(&[8, 2], &mut rng),
    });
    bad.save(&path).unwrap();
    let e = CromWeights::load(&path).unwrap_err().to_string();
    assert!(e.contains("encoder gives 2 latents"), "{e}");
    // A non-positive displacement scale.
    let mut bad = good;
    bad.displacement_scale = 0.0;
    bad.save(&path).unwrap();
    let e = CromWeights::load(&path).unwrap_err().to_string();
    assert!(e.contains("displacement_scale"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

/// A one-layer decoder u = q (three latents, each a uniform translation; no hidden layer, so
/// no activation): with no pins and gravity only, CROM's latent run of a scene must be the
/// full-space run, a rigid fall.
fn translation_model(dir: &std::path::Path) -> std::path::PathBuf {
    let mut weight = vec![0f32; 6 * 3];
    for k in 0..3 {
        weight[(3 + k) * 3 + k] = 1.0;
    }
    let model = CromWeights {
        latent: 3,
        activation: Activation::Elu,
        center: [0.0; 3],
        scale: 1.0,
        displacement_scale: 1.0,
        decoder: vec![DenseLayer {
            inputs: 6,
            outputs: 3,
            weight,
            bias: vec![0.0; 3],
        }],
        encoder: None,
        frame: None,
    };
    let path = dir.join("translation.json");
    model.save(&path).unwrap();
    path
}

#[test]
fn a_crom_scene_runs_end_to_end_and_a_translation_decoder_falls_as_full_space() {
    let dir = std::env::temp_dir().join(format!("romflex-crom-scene-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let model = translation_model(&dir);
    let scene_text = |integrator: &str| {
        format!(
            r#"
[mesh]
box = {{ size = [0.5, 0.2, 0.2], cells = [4, 2, 2] }}
[material]
model = "stable-neo-hookean"
youngs = 1e4
poisson = 0.3
density = 500.0
[solve]
dt = 0.02
steps = 25
tol = 1e-12
gravity = [0.0, -3.0, -9.81]
integrator = "{integrator}"
[subspace]
kind = "crom"
model = "{}"
clusters = 8
"#,
            model.display()
        )
    };
    let full_scene =
        romflex::scene::Scene::from_str(&scene_text("full"), &dir.join("full.toml")).unwrap();
    let crom_scene =
        romflex::scene::Scene::from_str(&scene_text("reduced"), &dir.join("crom.toml")).unwrap();
    let body = romflex::scene::prepare(&crom_scene).unwrap();
    let (mut crom, report) = romflex::run::build_simulator(&crom_scene, &body).unwrap();
    let report = report.unwrap();
    assert_eq!(report.dim, 3);
    assert!(matches!(crom, romflex::run::Simulator::Latent(_)));
    let (mut full, _) = romflex::run::build_simulator(&full_scene, &body).unwrap();
    let mut worst = 0.0f64;
    for _ in 0..25 {
        let s = crom.step(romflex::scene::SolveKind::Dynamic).unwrap();
        assert!(s.converged);
        full.step(romflex::scene::SolveKind::Dynamic).unwrap();
        worst = worst.max(relative_difference(
            &crom.displacement(),
            &full.displacement(),
        ));
    }
    // Implicit Euler of a rigid fall: u_n = h² g n(n+1)/2, in both.
    let n = 25.0;
    let expected = 0.02f64.powi(2) * 9.81 * n * (n + 1.0) / 2.0;
    let uz = crom.displacement()[2];
    eprintln!("translation decoder vs full space: {worst:e}; fall {uz} vs {expected}");
    assert!(worst < 1e-9, "{worst:e}");
    assert!(
        (uz + expected).abs() < 1e-9 * expected,
        "{uz} vs {expected}"
    );
    // The velocities are the decoder's: the fall speed h g n.
    assert!((crom.velocities()[2] + 0.02 * 9.81 * n).abs() < 1e-9);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_crom_scene_without_a_model_names_the_key() {
    let text = r#"
[mesh]
box = { size = [0.5, 0.2, 0.2], cells = [4, 2, 2] }
[material]
model = "arap"
youngs = 1e4
poisson = 0.3
density = 500.0
[solve]
integrator = "reduced"
[subspace]
kind = "crom"
"#;
    let e = romflex::scene::Scene::from_str(text, std::path::Path::new("t.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("subspace.model"), "{e}");
}

#[test]
fn the_batched_decoder_equals_the_per_point_one() {
    let (_, body) = load(&beam([6, 2, 2], "arap"));
    for (activation, sizes) in [
        (Activation::Elu, vec![7, 24, 24, 3]),
        (Activation::Siren { omega0: 2.0 }, vec![7, 16, 3]),
        (Activation::Elu, vec![7, 3]),
    ] {
        let mut rng = Rng(21);
        let model = CromWeights {
            latent: 4,
            activation,
            center: [0.5, 0.1, 0.1],
            scale: 2.0,
            displacement_scale: 0.3,
            decoder: random_layers(&sizes, &mut rng),
            encoder: None,
            frame: None,
        };
        let decoder =
            NeuralDecoder::new(model, body.mesh.vertices.clone(), Some(&body.pinned)).unwrap();
        let vertices: Vec<usize> = (0..body.mesh.num_vertices()).rev().step_by(2).collect();
        let q = [0.3, -0.7, 0.1, 0.5];
        let mut jac = vec![0.0; 12 * vertices.len()];
        let u = decoder.decode_many(&vertices, &q, Some(&mut jac));
        let u_plain = decoder.decode_many(&vertices, &q, None);
        let mut scratch = DecodeScratch::default();
        let mut one = vec![0.0; 12];
        let mut worst = 0.0f64;
        for (i, &v) in vertices.iter().enumerate() {
            let ui = decoder.displacement(v, &q, Some(&mut one), &mut scratch);
            for c in 0..3 {
                worst = worst
                    .max((ui[c] - u[i][c]).abs())
                    .max((ui[c] - u_plain[i][c]).abs());
            }
            for (a, b) in one.iter().zip(&jac[12 * i..12 * i + 12]) {
                worst = worst.max((a - b).abs());
            }
            if body.pinned[v] {
                assert_eq!(u[i], [0.0; 3]);
            }
        }
        assert!(worst < 1e-12, "{sizes:?}: {worst:e}");
    }
}

/// The shipped cantilever models (data/crom, trained by train_swing.toml and
/// train_swing_licrom.toml) on the held-out load, against the full-space run: every step
/// converges, and CROM's trajectory error (measured 0.136) stays level with LiCROM's at the
/// same r (measured 0.207), its floor (measured 0.056) below its trajectory error. CROM's
/// error budget is consistent: its parts bound the trajectory error (the triangle
/// inequality), the exactly integrated run lies above the floor, the run as configured is
/// converged, and the tightly solved runs converge at every step.
#[test]
fn the_shipped_cantilever_decoder_tracks_the_held_out_swing() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/crom");
    let crom_model = dir.join("swing_crom_r4.json");
    let report = common::crom_beside(
        &dir.join("swing_g10.toml"),
        &crom_model,
        romflex::scene::SubspaceKind::Neural,
    );
    let crom = &report.runs[0];
    let licrom = &report.runs[1];
    eprintln!(
        "CROM {:.3} (floor {:.3}), LiCROM {:.3}",
        crom.trajectory_rel_error, crom.projection_rel_error, licrom.trajectory_rel_error
    );
    assert_eq!(crom.modes, 4);
    assert_eq!(
        crom.unconverged_steps + report.reference_unconverged_steps,
        0
    );
    assert!(
        crom.trajectory_rel_error < 0.25,
        "{}",
        crom.trajectory_rel_error
    );
    assert!(crom.trajectory_rel_error < 1.2 * licrom.trajectory_rel_error);
    assert!(
        crom.projection_rel_error < 0.1 && crom.projection_rel_error < crom.trajectory_rel_error
    );
    let budget = crom.budget.as_ref().expect("the budget was asked for");
    eprintln!(
        "CROM budget: Galerkin {:.3}, cubature {:.3}, convergence {:.2e} (unconverged {} / {})",
        budget.galerkin_rel_error,
        budget.cubature_rel_error,
        budget.convergence_rel_error,
        budget.galerkin_unconverged_steps,
        budget.converged_unconverged_steps
    );
    let parts =
        budget.galerkin_rel_error + budget.cubature_rel_error + budget.convergence_rel_error;
    assert!(crom.trajectory_rel_error <= parts * (1.0 + 1e-12));
    assert!(budget.galerkin_rel_error > crom.projection_rel_error);
    // Measured 3.9e-6: the run as configured (10 iterations) is converged to that level.
    assert!(budget.convergence_rel_error < 2e-5);
    // Both tightly solved runs converge at every step.
    assert_eq!(
        budget.galerkin_unconverged_steps + budget.converged_unconverged_steps,
        0
    );
}
