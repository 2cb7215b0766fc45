//! CROM training on a synthetic nonlinear motion: a bar turning about its axis through up to
//! 1.5 rad. One latent holds the whole motion (the angle); a linear basis of one vector cannot,
//! which the best rank-1 subspace (POD by SVD, computed here independently) shows. The trained
//! encoder → decoder reproduces its frames to the reported loss, the f64 decoder of the model
//! file agrees, held-out angles are recovered by projection, and a resumed run ends on the
//! bit-identical loss.

use romflex_training::crom::{CromCheckpoints, CromConfig, CromSchedule, strided_subset, train};
use romflex_training::licrom::TrainingSet;
use romflex_training::{Activation, CromWeights, DecodeScratch};

fn bar_points() -> Vec<[f64; 3]> {
    let mut points = Vec::new();
    for i in 0..12 {
        for j in 0..4 {
            for l in 0..4 {
                points.push([i as f64 / 11.0, 0.3 * j as f64 / 3.0, 0.3 * l as f64 / 3.0]);
            }
        }
    }
    points
}

/// The displacement of a turn by θ about the z axis through (0, 0.15, ·).
fn turned(points: &[[f64; 3]], theta: f64) -> Vec<f64> {
    let (s, c) = theta.sin_cos();
    points
        .iter()
        .flat_map(|x| {
            let (dx, dy) = (x[0], x[1] - 0.15);
            [c * dx - s * dy - dx, s * dx + c * dy - dy, 0.0]
        })
        .collect()
}

fn set(angles: &[f64]) -> TrainingSet {
    let points = bar_points();
    TrainingSet {
        weights: vec![1.0; points.len()],
        frames: angles.iter().map(|&t| turned(&points, t)).collect(),
        points,
    }
}

fn training_angles() -> Vec<f64> {
    (0..24).map(|f| 1.5 * f as f64 / 23.0).collect()
}

fn network() -> CromConfig {
    CromConfig {
        latent: 1,
        width: 32,
        depth: 3,
        encoder_width: 32,
        activation: Activation::Elu,
        frame: Default::default(),
    }
}

fn schedule(epochs: usize) -> CromSchedule {
    CromSchedule {
        epochs,
        batch_frames: 8,
        encoder_points: 96,
        decoder_points: 192,
        learning_rate: 3e-3,
        final_learning_rate: 2e-4,
        gradient_weight: 0.0,
        device: Default::default(),
        seed: 3,
    }
}

/// Relative error of `model` on `frames` with latents from `latent(frame)`.
fn relative_error(
    model: &CromWeights,
    points: &[[f64; 3]],
    frames: &[Vec<f64>],
    mut latent: impl FnMut(&[f64]) -> Vec<f64>,
) -> f64 {
    let mut scratch = DecodeScratch::default();
    let (mut num, mut den) = (0.0, 0.0);
    for u in frames {
        let q = latent(u);
        for (p, x) in points.iter().enumerate() {
            let g = model.decode(*x, &q, None, &mut scratch);
            for c in 0..3 {
                num += (g[c] - u[3 * p + c]).powi(2);
                den += u[3 * p + c].powi(2);
            }
        }
    }
    (num / den).sqrt()
}

/// The best rank-1 linear subspace's relative error on `frames` (SVD of the snapshot matrix).
fn rank_one_error(frames: &[Vec<f64>]) -> f64 {
    let a = nalgebra::DMatrix::from_fn(frames[0].len(), frames.len(), |i, j| frames[j][i]);
    let s = a.svd(false, false).singular_values;
    let total: f64 = s.iter().map(|v| v * v).sum();
    ((total - s[0] * s[0]) / total).sqrt()
}

/// Gauss–Newton on the single latent (the core's projection, written out for r = 1 here to
/// keep this crate free of the core).
fn project_1d(model: &CromWeights, points: &[[f64; 3]], u: &[f64], mut q: f64) -> f64 {
    let mut scratch = DecodeScratch::default();
    let mut jac = [0.0; 3];
    for _ in 0..20 {
        let (mut jtj, mut jtr) = (0.0, 0.0);
        for (p, x) in points.iter().enumerate() {
            let g = model.decode(*x, &[q], Some(&mut jac), &mut scratch);
            for c in 0..3 {
                jtj += jac[c] * jac[c];
                jtr += jac[c] * (g[c] - u[3 * p + c]);
            }
        }
        q -= jtr / jtj;
    }
    q
}

#[test]
fn one_latent_holds_a_rotation_that_one_linear_vector_cannot() {
    let train_set = set(&training_angles());
    let trained = train(
        &train_set,
        None,
        &network(),
        &schedule(400),
        &CromCheckpoints::default(),
        |_| {},
    )
    .unwrap();
    let first = trained.history[0].loss;
    let last = trained.history.last().unwrap().loss;
    let model = &trained.weights;
    let points = &train_set.points;
    let subset = strided_subset(points.len(), 96);
    assert_eq!(subset, trained.encoder_subset);
    let sub_points: Vec<[f64; 3]> = subset.iter().map(|&p| points[p]).collect();
    // Encoder → decoder over every training frame, in f64 from the model file's numbers.
    let encoded = relative_error(model, points, &train_set.frames, |u| {
        let disp: Vec<[f64; 3]> = subset
            .iter()
            .map(|&p| [u[3 * p], u[3 * p + 1], u[3 * p + 2]])
            .collect();
        model.encode(&sub_points, &disp).unwrap()
    });
    // Held-out angles between the training ones, latents by projection (no encoder).
    let held_out: Vec<f64> = (0..8).map(|f| 1.5 * (f as f64 + 0.5) / 8.0).collect();
    let held = set(&held_out);
    let projected = relative_error(model, points, &held.frames, |u| {
        vec![project_1d(model, points, u, 0.0)]
    });
    let linear = rank_one_error(&held.frames);
    eprintln!(
        "loss {first:.3e} → {last:.3e} (relative error √loss {:.4}); encoder→decoder on the \
         training frames {encoded:.4}; held-out by projection {projected:.4}; best rank-1 \
         linear {linear:.4}; {:.0} samples/s",
        last.sqrt(),
        trained.samples_per_second
    );
    assert!(last < 0.01 * first, "{first} → {last}");
    // The reported loss is the relative squared error of the last epoch's random points: the
    // encoder's full reconstruction is within a factor 2 of its square root.
    assert!(
        encoded < 2.0 * last.sqrt() && encoded > 0.5 * last.sqrt(),
        "{encoded} vs √loss {}",
        last.sqrt()
    );
    assert!(projected <= encoded * 1.5, "{projected} vs {encoded}");
    assert!(projected < 0.3 * linear, "{projected} vs rank-1 {linear}");
    // The file round-trips bit for bit.
    let path = std::env::temp_dir().join(format!("romflex-crom-train-{}.json", std::process::id()));
    model.save(&path).unwrap();
    assert_eq!(&CromWeights::load(&path).unwrap(), model);
    std::fs::remove_file(&path).ok();
}

#[test]
fn a_resumed_crom_run_ends_on_the_bit_identical_loss() {
    let train_set = set(&training_angles());
    let dir = std::env::temp_dir().join(format!("romflex-crom-resume-{}", std::process::id()));
    let snapshot = dir.with_extension("epoch4");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&snapshot);
    let straight = train(
        &train_set,
        None,
        &network(),
        &schedule(8),
        &CromCheckpoints::default(),
        |_| {},
    )
    .unwrap();
    let ck = CromCheckpoints {
        dir: Some(dir.clone()),
        every: 4,
        resume: false,
    };
    train(&train_set, None, &network(), &schedule(8), &ck, |e| {
        if e.epoch == 3 {
            std::fs::create_dir_all(&snapshot).unwrap();
            for f in ["field.bpk", "optimizer.bpk", "state.json"] {
                std::fs::copy(dir.join(f), snapshot.join(f)).unwrap();
            }
        }
    })
    .unwrap();
    let resumed = train(
        &train_set,
        None,
        &network(),
        &schedule(8),
        &CromCheckpoints {
            dir: Some(snapshot.clone()),
            every: 4,
            resume: true,
        },
        |_| {},
    )
    .unwrap();
    assert_eq!(resumed.epochs_run, 4);
    assert_eq!(resumed.history.len(), 8);
    assert_eq!(
        resumed.history.last().unwrap().loss.to_bits(),
        straight.history.last().unwrap().loss.to_bits()
    );
    assert_eq!(resumed.weights, straight.weights);
    // A checkpoint of another network is refused, naming the directory.
    let mut other = network();
    other.width = 16;
    let e = train(
        &train_set,
        None,
        &other,
        &schedule(8),
        &CromCheckpoints {
            dir: Some(snapshot.clone()),
            every: 4,
            resume: true,
        },
        |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("another network"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&snapshot);
}

/// The decoder's ∂g/∂X against the turn's analytic R(θ) − I, by central differences of the f64
/// decoder at every point of the held-out frames (latents by projection): relative error.
fn gradient_error(model: &CromWeights, points: &[[f64; 3]], angles: &[f64]) -> f64 {
    let mut scratch = DecodeScratch::default();
    let (mut num, mut den) = (0.0, 0.0);
    for &theta in angles {
        let u = turned(points, theta);
        let q = [project_1d(model, points, &u, 0.0)];
        let (s, c) = theta.sin_cos();
        let exact = [[c - 1.0, -s, 0.0], [s, c - 1.0, 0.0], [0.0, 0.0, 0.0]];
        for x in points {
            for d in 0..3 {
                let (mut xp, mut xm) = (*x, *x);
                xp[d] += 1e-4;
                xm[d] -= 1e-4;
                let gp = model.decode(xp, &q, None, &mut scratch);
                let gm = model.decode(xm, &q, None, &mut scratch);
                for k in 0..3 {
                    let fd = (gp[k] - gm[k]) / 2e-4;
                    num += (fd - exact[k][d]).powi(2);
                    den += exact[k][d].powi(2);
                }
            }
        }
    }
    (num / den).sqrt()
}

#[test]
fn the_gradient_loss_trains_the_decoders_strain() {
    let angles = training_angles();
    let train_set = set(&angles);
    // ∂u/∂X of the turn, 9 per point (3c + d), the same at every point.
    let gradients: Vec<Vec<f64>> = angles
        .iter()
        .map(|&t| {
            let (s, c) = t.sin_cos();
            let g = [c - 1.0, -s, 0.0, s, c - 1.0, 0.0, 0.0, 0.0, 0.0];
            (0..train_set.points.len()).flat_map(|_| g).collect()
        })
        .collect();
    let mut with = schedule(400);
    with.gradient_weight = 1.0;
    let held_out: Vec<f64> = (0..8).map(|f| 1.5 * (f as f64 + 0.5) / 8.0).collect();
    let plain = train(
        &train_set,
        None,
        &network(),
        &schedule(400),
        &CromCheckpoints::default(),
        |_| {},
    )
    .unwrap();
    let strained = train(
        &train_set,
        Some(&gradients),
        &network(),
        &with,
        &CromCheckpoints::default(),
        |_| {},
    )
    .unwrap();
    let points = &train_set.points;
    let (e_plain, e_strained) = (
        gradient_error(&plain.weights, points, &held_out),
        gradient_error(&strained.weights, points, &held_out),
    );
    eprintln!(
        "held-out ∂g/∂X error: values only {e_plain:.4}, with the gradient loss {e_strained:.4}"
    );
    assert!(e_strained < 0.5 * e_plain, "{e_strained} vs {e_plain}");
    // Asking for the term without targets is a clear error.
    let e = train(
        &train_set,
        None,
        &network(),
        &with,
        &CromCheckpoints::default(),
        |_| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("gradient_weight"), "{e}");
}
