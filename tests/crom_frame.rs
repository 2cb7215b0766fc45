//! A CROM decoder's rigid frame (`[network] frame`), without training: its Jacobian against
//! central differences, the removal of a snapshot's rigid motion (exact for rigid motion,
//! invariant under a further rotation), and the frame's point in dynamics: the spherical
//! pendulum with four deformation modes inside a rotation frame follows the full-space
//! reference, where the same modes (or seven) without it lock.

mod common;
#[cfg(feature = "train")]
use common::romflex;
use common::{Rng, load, random_layers, rotation};
use romflex::body::Body;
use romflex::crom::frame::{FramedDecoder, remove_rigid_motion, training_frame};
use romflex::crom::{LatentDecoder, LinearDecoder, NeuralDecoder};
use romflex::fem::ElementGeometry;
use romflex::fem::mass::lumped_vertex_masses;
use romflex::sim::{MassKind, SimConfig};
use romflex::subspace::modes::ModeKind;
use romflex_training::{Activation, CromFrame, CromWeights, DecodeScratch, FrameKind};
use std::sync::Arc;

fn random_network(r: usize, seed: u64) -> CromWeights {
    let mut rng = Rng(seed);
    let sizes = [3 + r, 24, 24, 3];
    CromWeights {
        latent: r,
        activation: Activation::Elu,
        center: [0.5, 0.05, 0.05],
        scale: 2.0,
        displacement_scale: 0.05,
        decoder: random_layers(&sizes, &mut rng),
        encoder: None,
        frame: None,
    }
}

fn bar_points() -> Vec<[f64; 3]> {
    let mut p = Vec::new();
    for i in 0..9 {
        for j in 0..3 {
            for k in 0..3 {
                p.push([i as f64 / 8.0, 0.05 * j as f64, 0.05 * k as f64]);
            }
        }
    }
    p
}

#[test]
fn framed_decoder_jacobian_matches_central_differences() {
    let points = bar_points();
    let rd = 3;
    for translation in [false, true] {
        let frame = CromFrame {
            pivot: [0.0, 0.05, 0.05],
            translation,
        };
        let inner = NeuralDecoder::new(random_network(rd, 5), points.clone(), None).unwrap();
        let mut pinned = vec![false; points.len()];
        pinned[4] = true;
        let dec = FramedDecoder::new(inner, frame, points.clone(), Some(&pinned)).unwrap();
        let r = dec.latent_dim();
        assert_eq!(r, frame.latents() + rd);
        let mut rng = Rng(3);
        let mut scratch = DecodeScratch::default();
        let mut worst = 0.0f64;
        for trial in 0..8 {
            // Rotations up to ~2.6 rad, where the right Jacobian is far from the identity.
            let q: Vec<f64> = (0..r)
                .map(|i| if i < 3 { 1.5 * rng.sym() } else { rng.sym() })
                .collect();
            let vertices: Vec<usize> = (0..points.len()).step_by(3 + trial % 2).collect();
            let mut jac = vec![0.0; 3 * r * vertices.len()];
            let many = dec.decode_many(&vertices, &q, Some(&mut jac));
            for (i, &v) in vertices.iter().enumerate() {
                let mut one_jac = vec![0.0; 3 * r];
                let one = dec.displacement(v, &q, Some(&mut one_jac), &mut scratch);
                // The batched and the per-point paths agree (roundoff of the batched products).
                for c in 0..3 {
                    assert!((one[c] - many[i][c]).abs() < 1e-12, "vertex {v}");
                }
                let j = &jac[3 * r * i..3 * r * (i + 1)];
                for (a, b) in one_jac.iter().zip(j) {
                    assert!((a - b).abs() < 1e-12, "vertex {v}: {a} vs {b}");
                }
                if pinned[v] {
                    assert!(one == [0.0; 3] && j.iter().all(|&x| x == 0.0));
                }
                let eps = 1e-6;
                for k in 0..r {
                    let (mut qp, mut qm) = (q.clone(), q.clone());
                    qp[k] += eps;
                    qm[k] -= eps;
                    let up = dec.displacement(v, &qp, None, &mut scratch);
                    let um = dec.displacement(v, &qm, None, &mut scratch);
                    for c in 0..3 {
                        let fd = (up[c] - um[c]) / (2.0 * eps);
                        worst = worst.max((fd - j[c * r + k]).abs());
                    }
                }
            }
        }
        eprintln!("translation {translation}: worst |∂u/∂q − central difference| {worst:e}");
        // Displacements O(1) m, central differences at 1e-6: truncation ~1e-12, roundoff 1e-10.
        assert!(worst < 1e-8, "{worst:e}");
    }
}

/// u of the points moved by `rot` about `pivot`, then by `t`, after the deformation `d`.
fn moved(
    points: &[[f64; 3]],
    d: &[f64],
    rot: &nalgebra::Matrix3<f64>,
    pivot: [f64; 3],
    t: [f64; 3],
) -> Vec<f64> {
    let p = nalgebra::Vector3::from(pivot);
    let mut u = Vec::new();
    for (i, x) in points.iter().enumerate() {
        let x = nalgebra::Vector3::from(*x);
        let y = x - p + nalgebra::Vector3::new(d[3 * i], d[3 * i + 1], d[3 * i + 2]);
        let moved = p + nalgebra::Vector3::from(t) + rot * y;
        u.extend((moved - x).iter());
    }
    u
}

#[test]
fn removing_rigid_motion_is_exact_for_rigid_motion_and_invariant_under_rotation() {
    let points = bar_points();
    let n = points.len();
    let weights: Vec<f64> = (0..n).map(|i| 1.0 + (i % 5) as f64 * 0.1).collect();
    let zero = vec![0.0; 3 * n];
    // A bend: d = (0, 0, −0.2 x²) (no rigid part of its own only approximately).
    let bend: Vec<f64> = points
        .iter()
        .flat_map(|p| [0.0, 0.0, -0.2 * p[0] * p[0]])
        .collect();
    for kind in [FrameKind::Rotation, FrameKind::Rigid] {
        let mut pinned = vec![false; n];
        pinned[4] = true; // (0, 0.05, 0.05)
        let frame = training_frame(kind, &points, &weights, Some(&pinned))
            .unwrap()
            .unwrap();
        let t = if frame.translation {
            [0.3, -0.2, 1.1]
        } else {
            [0.0; 3]
        };
        let r0 = rotation([0.3, 1.0, -0.4], 2.4);
        // Pure rigid motion: no deformation left, and R and t are recovered.
        let (d, rot, tr) = remove_rigid_motion(
            &frame,
            &points,
            &weights,
            &moved(&points, &zero, &r0, frame.pivot, t),
        )
        .unwrap();
        let worst = d.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(worst < 1e-13, "{kind:?}: rigid motion left {worst:e}");
        assert!((rot - r0).norm() < 1e-13 && (tr - nalgebra::Vector3::from(t)).norm() < 1e-13);
        // A bent body: turning it further does not change what is left.
        let bent = moved(&points, &bend, &r0, frame.pivot, t);
        let (d1, rot1, _) = remove_rigid_motion(&frame, &points, &weights, &bent).unwrap();
        let q = rotation([1.0, -0.5, 0.2], 1.3);
        let (d2, rot2, _) = remove_rigid_motion(
            &frame,
            &points,
            &weights,
            &moved(&points, &d1, &(q * rot1), frame.pivot, t),
        )
        .unwrap();
        let diff = d1
            .iter()
            .zip(&d2)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(diff < 1e-13, "{kind:?}: {diff:e}");
        assert!((rot2 - q * rot1).norm() < 1e-12);
        // The bend survives (0.2 m at the tip, less the part a rotation takes up).
        let size = d1.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(size > 0.02 && size < 0.2, "{kind:?}: {size}");
    }
    // A rotation frame without pins, and mismatched lengths, are named errors.
    let err = training_frame(FrameKind::Rotation, &points, &weights, None).unwrap_err();
    assert!(err.to_string().contains("network.frame"), "{err}");
    let err = training_frame(FrameKind::Rigid, &points, &weights[1..], None).unwrap_err();
    assert!(err.to_string().contains("network.frame"), "{err}");
    // So is a model file whose frame has no finite pivot.
    let mut model = random_network(2, 1);
    model.frame = Some(CromFrame {
        pivot: [0.0, f64::NAN, 0.0],
        translation: false,
    });
    let err = model.validate().unwrap_err();
    assert!(err.to_string().contains("frame.pivot"), "{err}");
}

/// The spherical pendulum of `data/crom`, `steps` steps.
fn pendulum(steps: usize) -> Body {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/data/crom/pendulum_v1.5.toml"
    ))
    .unwrap();
    let text = text.replace("steps = 120", &format!("steps = {steps}"));
    load(&text).1
}

fn run(
    body: &Body,
    decoder: Arc<dyn LatentDecoder>,
    cfg: SimConfig,
    steps: usize,
) -> (Vec<Vec<f64>>, usize) {
    let mut sim = common::every_tet_latent_sim(body, decoder, cfg);
    sim.set_velocity(&body.velocity).unwrap();
    let mut unconverged = 0;
    let frames = (0..steps)
        .map(|_| {
            unconverged += usize::from(!sim.step().unwrap().converged);
            sim.displacement()
        })
        .collect();
    (frames, unconverged)
}

#[test]
fn a_rotation_frame_lets_four_modes_swing_like_the_full_space_pendulum() {
    let steps = 120;
    let body = pendulum(steps);
    let cfg = SimConfig {
        dt: 0.01,
        gravity: [0.0, 0.0, -10.0],
        mass: MassKind::Lumped,
        newton_tol: 1e-12,
        max_newton_iters: 100,
        ..SimConfig::default()
    };
    let mut full = body.full_space_sim(cfg).unwrap();
    let reference: Vec<Vec<f64>> = (0..steps)
        .map(|s| {
            assert!(full.step().unwrap().converged, "full step {s}");
            full.displacement()
        })
        .collect();
    let geom = ElementGeometry::new(&body.mesh).unwrap();
    let mass = lumped_vertex_masses(&body.mesh, &geom, &body.materials.density());
    let error = |frames: &[Vec<f64>]| {
        let (mut e, mut s) = (0.0, 0.0);
        for (f, r) in frames.iter().zip(&reference) {
            for i in 0..f.len() {
                e += mass[i / 3] * (f[i] - r[i]).powi(2);
                s += mass[i / 3] * r[i].powi(2);
            }
        }
        (e / s).sqrt()
    };
    // Displacement modes held at the pin: the first three are its infinitesimal rotations
    // (zero energy about a ball joint), which the frame replaces; the next four bend and twist.
    let modes = body
        .eigenmodes(ModeKind::Displacement, 10, MassKind::Lumped, None)
        .unwrap()
        .basis
        .to_dense();
    let columns = |range: std::ops::Range<usize>| {
        faer::Mat::from_fn(modes.nrows(), range.len(), |i, j| {
            modes[(i, range.start + j)]
        })
    };
    let pivot = body.mesh.vertices[body.pinned.iter().position(|&p| p).unwrap()];
    let frame = CromFrame {
        pivot,
        translation: false,
    };
    let framed_run = |k: usize| {
        let framed = FramedDecoder::new(
            LinearDecoder::new(columns(3..3 + k)).unwrap(),
            frame,
            body.mesh.vertices.clone(),
            Some(&body.pinned),
        )
        .unwrap();
        let (frames, unconverged) = run(&body, Arc::new(framed), cfg, steps);
        (error(&frames), unconverged)
    };
    let framed: Vec<(usize, f64, usize)> = [1, 2, 4, 5]
        .into_iter()
        .map(|k| {
            let (e, u) = framed_run(k);
            (k, e, u)
        })
        .collect();
    let mut linear = Vec::new();
    for k in [4, 7] {
        let (frames, unconverged) = run(
            &body,
            Arc::new(LinearDecoder::new(columns(0..k)).unwrap()),
            cfg,
            steps,
        );
        linear.push((k, error(&frames), unconverged));
    }
    eprintln!(
        "pendulum trajectory error (modes, error, unconverged steps): rotation frame + modes \
         {framed:?}; linear modes {linear:?}"
    );
    for &(k, _, unconverged) in &framed {
        assert_eq!(unconverged, 0, "frame + {k} modes");
    }
    // Measured 0.070 / 0.024 / 0.010 / 0.011 for 1 / 2 / 4 / 5 modes in the frame; 0.97 and 0.96
    // for 4 and 7 modes without it.
    let (one, four) = (framed[0].1, framed[2].1);
    assert!(one < 0.2, "frame + 1 mode: {one}");
    assert!(four < 0.03, "frame + 4 modes: {four}");
    assert!(
        four < 0.5 * one,
        "more modes in the frame: {four} against {one}"
    );
    for &(k, e, unconverged) in &linear {
        assert_eq!(unconverged, 0, "{k} linear modes");
        assert!(
            e > 0.8 && e > 10.0 * four,
            "{k} linear modes: {e} against {four}"
        );
    }
}

/// The shipped rotation-frame decoder (`data/crom/train_pendulum_frame_r4.toml`: 3 rotation
/// latents and 1 for the network) on the held-out pendulum, against POD with the same r = 4
/// trained on the same four runs (out of sample), both on 50 sample clusters, and against
/// the full-space reference.
#[test]
fn the_shipped_rotation_frame_decoder_swings_the_held_out_pendulum() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/crom");
    let crom_model = dir.join("pendulum_crom_frame_r4.json");
    let model = romflex::crom::load_model(&crom_model).unwrap();
    assert_eq!((model.latent, model.latent_size()), (1, 4));
    let report = common::crom_beside(
        &dir.join("pendulum_v1.5.toml"),
        &crom_model,
        romflex::scene::SubspaceKind::Pod,
    );
    let (crom, pod) = (&report.runs[0], &report.runs[1]);
    let budget = crom.budget.as_ref().expect("the budget was asked for");
    eprintln!(
        "pendulum, r = 4: CROM with a rotation frame {:.4} (floor {:.4}, Galerkin {:.4}), POD {:.4}",
        crom.trajectory_rel_error,
        crom.projection_rel_error,
        budget.galerkin_rel_error,
        pod.trajectory_rel_error
    );
    assert_eq!((crom.modes, pod.modes), (4, 4));
    assert!(!pod.in_sample);
    assert_eq!(
        crom.unconverged_steps
            + report.reference_unconverged_steps
            + budget.galerkin_unconverged_steps,
        0
    );
    // Measured 0.024 (Galerkin 0.035, floor 0.0089) against POD's 0.947.
    assert!(
        crom.trajectory_rel_error < 0.06,
        "{}",
        crom.trajectory_rel_error
    );
    assert!(
        budget.galerkin_rel_error < 0.08,
        "{}",
        budget.galerkin_rel_error
    );
    assert!(crom.trajectory_rel_error < 0.1 * pod.trajectory_rel_error);
    assert!(crom.projection_rel_error < crom.trajectory_rel_error);
}

/// A rotation-frame model on a body with no pins would hold it at the pivot: a named error.
#[test]
fn a_rotation_frame_model_on_a_free_body_is_refused() {
    let mut body = pendulum(2);
    body.pinned.iter_mut().for_each(|p| *p = false);
    let model = romflex::crom::load_model(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("data/crom/pendulum_crom_frame_r4.json"),
    )
    .unwrap();
    let err = romflex::crom::scene::latent_sim(&body, &model, 10, 1, SimConfig::default())
        .err()
        .expect("refused");
    assert!(err.to_string().contains("frame = \"rigid\""), "{err}");
}

/// `romflex train` with `frame = "rotation"` end to end (feature `train`): the model records
/// the pins' centroid as its pivot and r = 3 + 1, a scene simulates with it, and a rotation
/// frame for scenes without pins is refused naming the key.
#[cfg(feature = "train")]
#[test]
fn romflex_train_writes_a_rotation_frame_model_that_simulates() {
    let dir = std::env::temp_dir().join(format!("romflex-crom-frame-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let bar = |velocity: f64, pin: bool, sub: &str| {
        format!(
            "[mesh]\nbox = {{ size = [1.0, 0.1, 0.1], cells = [8, 1, 1] }}\n[material]\n\
             model = \"arap\"\nyoungs = 1e6\npoisson = 0.3\ndensity = 1000.0\n{}\
             [initial]\nvelocity = [0.0, {velocity}, 0.0]\n[solve]\nkind = \"dynamic\"\n\
             dt = 0.01\nsteps = 15\ngravity = [0.0, 0.0, -10.0]\nintegrator = \"{}\"\n{sub}",
            if pin {
                "[[pin]]\ncenter = [0.0, 0.0, 0.0]\nradius = 0.01\n"
            } else {
                ""
            },
            if sub.is_empty() { "full" } else { "reduced" }
        )
    };
    std::fs::write(dir.join("a.toml"), bar(1.0, true, "")).unwrap();
    std::fs::write(dir.join("b.toml"), bar(-0.5, true, "")).unwrap();
    std::fs::write(dir.join("free.toml"), bar(1.0, false, "")).unwrap();
    let config = |scenes: &str| {
        format!(
            "[data]\nscenes = [{scenes}]\n[network]\nkind = \"crom\"\nlatent = 1\n\
             frame = \"rotation\"\nwidth = 16\ndepth = 2\nencoder_width = 16\n[schedule]\n\
             epochs = 5\nbatch_frames = 6\nencoder_points = 20\ndecoder_points = 20\n\
             learning_rate = 1e-3\nseed = 1\n[output]\nmodel = \"out/crom.json\"\n"
        )
    };
    std::fs::write(dir.join("train.toml"), config("\"a.toml\", \"b.toml\"")).unwrap();
    let (code, out, err) = romflex(&["train", "train.toml", "--json"], &dir);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["latent"], 4, "{v}");
    let model = romflex::crom::load_model(&dir.join("out/crom.json")).unwrap();
    let frame = model.frame.expect("the model records its frame");
    // The only pinned vertex is the corner at the origin.
    assert_eq!((frame.pivot, frame.translation), ([0.0; 3], false));
    assert_eq!((model.latent, model.latent_size()), (1, 4));
    let sub = "[subspace]\nkind = \"crom\"\nmodel = \"out/crom.json\"\nclusters = 10\n";
    std::fs::write(dir.join("c.toml"), bar(0.7, true, sub)).unwrap();
    let (code, out, err) = romflex(&["simulate", "c.toml", "--json"], &dir);
    assert_eq!(code, 0, "{err}");
    let s: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(
        (s["steps"].as_u64(), s["subspace"]["dim"].as_u64()),
        (Some(15), Some(4)),
        "{s}"
    );
    std::fs::write(dir.join("train_free.toml"), config("\"free.toml\"")).unwrap();
    let (code, _, err) = romflex(&["train", "train_free.toml"], &dir);
    assert_eq!(code, 1);
    assert!(
        err.contains("network.frame") && err.contains("pins"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A free bar spun at 10 rad/s for 3 s (2.6 turns of its tip; implicit Euler slows the spin)
/// with a rigid frame around four of its deformation modes, against the full-space run: past
/// each half turn the latent's rotation vector is moved to the equivalent one below π, and the
/// motion goes on as in full space. Without that a step fails to converge after 2 s, where
/// |ω| nears 2π and the exponential map's Jacobian turns singular.
#[test]
fn a_rigid_frame_keeps_spinning_past_a_full_turn_as_the_full_space_does() {
    let (_, mut body) = load(
        "[mesh]\nbox = { size = [1.0, 0.1, 0.1], cells = [10, 1, 1] }\n[material]\n\
         model = \"arap\"\nyoungs = 1e6\npoisson = 0.3\ndensity = 1000.0\n[solve]\n\
         kind = \"dynamic\"\ndt = 0.01\nsteps = 300\ngravity = [0.0, 0.0, 0.0]\n",
    );
    let geom = ElementGeometry::new(&body.mesh).unwrap();
    let mass = lumped_vertex_masses(&body.mesh, &geom, &body.materials.density());
    let frame = training_frame(FrameKind::Rigid, &body.mesh.vertices, &mass, None)
        .unwrap()
        .unwrap();
    // ω = 10 rad/s about z through the centre of mass.
    let spin = nalgebra::Vector3::new(0.0, 0.0, 10.0);
    let tip = body.mesh.vertices.iter().position(|x| x[0] == 1.0).unwrap();
    let c = nalgebra::Vector3::from(frame.pivot);
    body.velocity = body
        .mesh
        .vertices
        .iter()
        .flat_map(|x| {
            let v = spin.cross(&(nalgebra::Vector3::from(*x) - c));
            [v.x, v.y, v.z]
        })
        .collect();
    let steps = 300;
    let cfg = SimConfig {
        dt: 0.01,
        gravity: [0.0; 3],
        mass: MassKind::Lumped,
        newton_tol: 1e-12,
        max_newton_iters: 100,
        ..SimConfig::default()
    };
    let mut full = body.full_space_sim(cfg).unwrap();
    // The free body's displacement modes: six rigid ones (zero energy) that the frame
    // replaces, then the deformations.
    let modes = body
        .eigenmodes(ModeKind::Displacement, 10, MassKind::Lumped, None)
        .unwrap()
        .basis
        .to_dense();
    let inner = LinearDecoder::new(faer::Mat::from_fn(modes.nrows(), 4, |i, j| {
        modes[(i, 6 + j)]
    }))
    .unwrap();
    let framed = FramedDecoder::new(inner, frame, body.mesh.vertices.clone(), None).unwrap();
    let mut sim = common::every_tet_latent_sim(&body, Arc::new(framed), cfg);
    sim.set_velocity(&body.velocity).unwrap();
    let (mut err, mut size, mut turned, mut largest) = (0.0, 0.0, 0.0, 0.0f64);
    let mut previous = vec![0.0; 3 * body.mesh.num_vertices()];
    for s in 0..steps {
        assert!(full.step().unwrap().converged, "full step {s}");
        let stats = sim.step().unwrap();
        assert!(stats.converged, "latent step {s}: {stats:?}");
        let omega = &sim.latent()[..3];
        largest = largest.max(omega.iter().map(|w| w * w).sum::<f64>().sqrt());
        let (a, b) = (sim.displacement(), full.displacement());
        for i in 0..a.len() {
            err += mass[i / 3] * (a[i] - b[i]).powi(2);
            size += mass[i / 3] * b[i].powi(2);
        }
        // The full-space tip's angle about the centre, unwrapped.
        let arm = |u: &[f64]| {
            let x = body.mesh.vertices[tip];
            (x[1] + u[3 * tip + 1] - c.y).atan2(x[0] + u[3 * tip] - c.x)
        };
        let before = if s == 0 { 0.0 } else { arm(&previous) };
        let mut delta = arm(&b) - before;
        if delta < -std::f64::consts::PI {
            delta += 2.0 * std::f64::consts::PI;
        }
        turned += delta;
        previous = b;
    }
    let error = (err / size).sqrt();
    eprintln!(
        "spinning bar, {turned:.1} rad: trajectory error {error:.2e}, largest |ω| {largest:.3}"
    );
    assert!(turned > 2.0 * std::f64::consts::PI);
    assert!(largest <= std::f64::consts::PI + 0.2, "{largest}");
    // Measured 0.030.
    assert!(error < 0.08, "{error:e}");
}
