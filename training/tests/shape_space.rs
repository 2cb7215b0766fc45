//! The shape-space trainer's pieces: forward-mode gradients against finite differences, the
//! ordered Gram–Schmidt, the loss's tensor formulas against a direct f64 computation, and
//! training on a 1-parameter box family (deterministic, resumable).

use romflex_training::Activation;
use romflex_training::shape_space::{
    ShapeCheckpoints, ShapeDomain, ShapeNetConfig, ShapeSample, ShapeSampler, ShapeSchedule,
    initial_weights, loss_on, ordered_gram_schmidt, orthogonalized_rayleigh, train,
    values_and_gradients,
};

fn domain() -> ShapeDomain {
    ShapeDomain {
        center: [0.6, 0.5, 0.25],
        scale: 2.0 / 1.2,
        beta_lo: vec![0.6],
        beta_hi: vec![1.2],
        family: serde_json::json!({"kind": "test boxes"}),
    }
}

fn config(activation: Activation) -> ShapeNetConfig {
    ShapeNetConfig {
        functions: 6,
        width: 24,
        depth: 2,
        activation,
        fourier_features: 6,
        fourier_scale: 1.0,
        objective: romflex_training::Objective::Laplace,
    }
}

/// Boxes [0, a] × [0, 1] × [0, 0.5] on a jittered grid (a small, fixed-seed sampler).
struct Boxes;

fn lcg(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*state >> 11) as f64 / (1u64 << 53) as f64
}

fn box_sample(a: f64, per_axis: [usize; 3], seed: u64) -> ShapeSample {
    let size = [a, 1.0, 0.5];
    let mut state = seed.wrapping_add(17);
    let mut points = Vec::new();
    for i in 0..per_axis[0] {
        for j in 0..per_axis[1] {
            for k in 0..per_axis[2] {
                let idx = [i, j, k];
                points.push(std::array::from_fn(|d| {
                    size[d] * (idx[d] as f64 + lcg(&mut state)) / per_axis[d] as f64
                }));
            }
        }
    }
    let w = a * 0.5 / points.len() as f64;
    ShapeSample {
        beta: vec![a],
        mass: vec![w; points.len()],
        stiffness: vec![w; points.len()],
        points,
    }
}

impl ShapeSampler for Boxes {
    fn sample(
        &self,
        step: usize,
        shapes: usize,
        _points: usize,
    ) -> romflex_training::Result<Vec<ShapeSample>> {
        Ok((0..shapes)
            .map(|s| {
                let mut st = (step * 31 + s) as u64;
                let a = 0.6 + 0.6 * lcg(&mut st);
                box_sample(a, [8, 8, 4], st)
            })
            .collect())
    }
}

fn check_gradients(activation: Activation) {
    let w = initial_weights(&config(activation), &domain(), 3).unwrap();
    let shape = box_sample(0.9, [3, 3, 2], 5);
    let (_, grads) = values_and_gradients(&w, &shape).unwrap();
    let m = w.functions;
    let rows = shape.points.len();
    let h = 2e-3;
    let mut worst: f64 = 0.0;
    let mut size: f64 = 0.0;
    for d in 0..3 {
        let shifted = |s: f64| {
            let mut moved = shape.clone();
            moved.points.iter_mut().for_each(|p| p[d] += s);
            values_and_gradients(&w, &moved).unwrap().0
        };
        let (plus, minus) = (shifted(h), shifted(-h));
        for p in 0..rows {
            for i in 0..m {
                let fd = (plus[p * m + i] - minus[p * m + i]) / (2.0 * h);
                let g = grads[(d * rows + p) * m + i];
                worst = worst.max((fd - g).abs());
                size = size.max(g.abs());
            }
        }
    }
    eprintln!("{activation:?}: forward-mode vs central differences {worst:e} of {size}");
    assert!(size > 0.1, "gradients too small to test: {size}");
    // Central differences in f32 with h = 2e-3: truncation ~h² (~h where a point crosses
    // ELU's kink of the second derivative), rounding ~1e-7/h.
    assert!(
        worst < 5e-4 * size,
        "{activation:?}: forward-mode gradient off by {worst} (largest {size})"
    );
}

#[test]
fn elu_gradients_match_finite_differences() {
    check_gradients(Activation::Elu);
}

#[test]
fn siren_gradients_match_finite_differences() {
    check_gradients(Activation::Siren { omega0: 3.0 });
}

#[test]
fn ordered_gram_schmidt_is_mass_orthonormal_and_sorted() {
    // Three functions with known quotients 0 (the constant), 9 and 4, made non-orthogonal by
    // a mixing matrix: φ = ψ A with ψ orthonormal.
    let m = 3;
    let lam = [0.0, 9.0, 4.0];
    let a = [[1.0, 0.3, -0.2], [0.0, 1.0, 0.5], [0.0, 0.0, 2.0]];
    let mut gm = vec![0.0; 9];
    let mut gk = vec![0.0; 9];
    for i in 0..m {
        for j in 0..m {
            for k in 0..m {
                gm[i * m + j] += a[k][i] * a[k][j];
                gk[i * m + j] += a[k][i] * lam[k] * a[k][j];
            }
        }
    }
    let (order, c) = ordered_gram_schmidt(&gm, &gk, m);
    assert_eq!(order[0], 0, "the constant goes first");
    for s in 0..m {
        for t in 0..m {
            let mut g = 0.0;
            for i in 0..m {
                for j in 0..m {
                    g += c[i * m + s] * gm[i * m + j] * c[j * m + t];
                }
            }
            let want = if s == t { 1.0 } else { 0.0 };
            assert!((g - want).abs() < 1e-12, "Gram ({s}, {t}) = {g}");
        }
    }
    let rq: Vec<f64> = (0..m)
        .map(|t| {
            let mut k = 0.0;
            for i in 0..m {
                for j in 0..m {
                    k += c[i * m + t] * gk[i * m + j] * c[j * m + t];
                }
            }
            k
        })
        .collect();
    assert!(rq[1] <= rq[2], "ordered by quotient: {rq:?}");
    // Span of {1, φ_1, φ_2} is all three ψ: the orthogonalized quotients are 0, then the least
    // quotient available after the constant, then the rest.
    assert!(rq[0].abs() < 1e-12);
}

#[test]
fn loss_formulas_match_a_direct_computation() {
    let w = initial_weights(&config(Activation::Elu), &domain(), 11).unwrap();
    let shape = box_sample(1.0, [10, 10, 5], 2);
    let (rq, gram) = orthogonalized_rayleigh(&w, &shape).unwrap();
    let (loss, tensor_rq) = loss_on(&w, &shape).unwrap();
    let m = w.functions;
    for s in 0..m {
        for t in 0..m {
            let want = if s == t { 1.0 } else { 0.0 };
            assert!(
                (gram[s * m + t] - want).abs() < 1e-4,
                "orthogonalized Gram ({s}, {t}) = {}",
                gram[s * m + t]
            );
        }
    }
    for t in 1..m {
        assert!(
            (rq[t] - tensor_rq[t]).abs() < 2e-3 * rq[t],
            "mode {t}: tensor formula {} vs direct {}",
            tensor_rq[t],
            rq[t]
        );
    }
    let direct: f64 = rq[1..].iter().map(|v| v.ln()).sum();
    assert!((loss - direct).abs() < 1e-3 * direct.abs().max(1.0));
}

fn schedule(steps: usize) -> ShapeSchedule {
    ShapeSchedule {
        steps,
        shapes_per_batch: 2,
        points_per_shape: 256,
        learning_rate: 3e-3,
        final_learning_rate: 1e-3,
        record_every: 10,
        device: Default::default(),
        seed: 4,
    }
}

#[test]
fn training_lowers_the_rayleigh_quotients_deterministically() {
    let run = || {
        train(
            &domain(),
            &Boxes,
            &config(Activation::Elu),
            &schedule(60),
            &ShapeCheckpoints::default(),
            |_, _| {},
        )
        .unwrap()
    };
    let a = run();
    let b = run();
    let numbers = |h: &[romflex_training::shape_space::ShapeRecord]| -> Vec<(f64, Vec<f64>)> {
        h.iter().map(|r| (r.loss, r.rayleigh.clone())).collect()
    };
    assert_eq!(
        numbers(&a.history),
        numbers(&b.history),
        "same seed, same history"
    );
    let first = a.history.first().unwrap().loss;
    let last = a.history.last().unwrap().loss;
    assert!(
        last < first - 1.0,
        "Σ log ρ should fall by more than 1 (a factor e in the quotients' product): {first} -> {last}"
    );
    assert!(a.samples_per_second > 0.0 && a.steps_run == 60);
}

#[test]
fn resume_ends_on_the_identical_loss() {
    let dir = std::env::temp_dir().join(format!("romflex-shape-resume-{}", std::process::id()));
    let snapshot = dir.with_extension("step20");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&snapshot);
    let net = config(Activation::Elu);
    let straight = train(
        &domain(),
        &Boxes,
        &net,
        &schedule(40),
        &ShapeCheckpoints::default(),
        |_, _| {},
    )
    .unwrap();
    // A run stopped after 20 steps: a checkpoint every record, copied when step 20 is done.
    let ck = ShapeCheckpoints {
        dir: Some(dir.clone()),
        every: 1,
        resume: false,
    };
    train(&domain(), &Boxes, &net, &schedule(40), &ck, |r, _| {
        if r.step == 19 {
            std::fs::create_dir_all(&snapshot).unwrap();
            for f in ["field.bpk", "optimizer.bpk", "state.json"] {
                std::fs::copy(dir.join(f), snapshot.join(f)).unwrap();
            }
        }
    })
    .unwrap();
    let from = |network: &ShapeNetConfig| {
        train(
            &domain(),
            &Boxes,
            network,
            &schedule(40),
            &ShapeCheckpoints {
                dir: Some(snapshot.clone()),
                every: 1,
                resume: true,
            },
            |_, _| {},
        )
    };
    let resumed = from(&net).unwrap();
    assert_eq!(resumed.steps_run, 20);
    assert_eq!(resumed.history.len(), straight.history.len());
    assert_eq!(
        straight.history.last().unwrap().loss,
        resumed.history.last().unwrap().loss,
        "a resumed run replays the same batches on the same state"
    );
    assert_eq!(straight.weights, resumed.weights);
    let mut other = net.clone();
    other.width = 8;
    let err = from(&other).unwrap_err();
    assert!(err.to_string().contains("another network"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&snapshot);
}
