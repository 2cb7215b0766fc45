//! The burn network against independent evaluations: the plain f64 evaluator of its exported
//! weights (values) and finite differences of that evaluator (input Jacobian).

use burn::tensor::Device;
use romflex_training::Activation;
use romflex_training::field::{FieldConfig, NeuralField, to_f32};

fn points() -> Vec<[f64; 3]> {
    (0..40)
        .map(|i| {
            let t = i as f64 * 0.37;
            [
                2.0 * (t.sin()),
                0.5 * (1.3 * t).cos(),
                0.3 * (0.7 * t).sin() + 1.0,
            ]
        })
        .collect()
}

fn check(activation: Activation) {
    let device = Device::flex();
    let config = FieldConfig {
        k: 4,
        width: 16,
        depth: 3,
        activation,
    };
    let field = NeuralField::new(&config, [0.1, -0.2, 1.0], 0.8, 3, &device);
    let pts = points();
    let weights = field.to_weights().unwrap();
    let (g, jac) = field.forward_with_jacobian(field.normalize(&pts, &device));
    let g = to_f32(g.into_data()).unwrap();
    let jac = to_f32(jac.into_data()).unwrap();
    let g64 = weights.evaluate(&pts);
    let out = 3 * config.k;
    let scale = g64.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (a, b) in g.iter().zip(&g64) {
        assert!((*a as f64 - b).abs() <= 1e-5 * scale, "burn {a} vs f64 {b}");
    }
    // Central differences of the f64 evaluator, h small against the field's length scale.
    let h = 1e-5;
    let p = pts.len();
    let mut worst = 0.0f64;
    let mut size = 0.0f64;
    for d in 0..3 {
        let plus: Vec<[f64; 3]> = pts
            .iter()
            .map(|x| {
                let mut y = *x;
                y[d] += h;
                y
            })
            .collect();
        let minus: Vec<[f64; 3]> = pts
            .iter()
            .map(|x| {
                let mut y = *x;
                y[d] -= h;
                y
            })
            .collect();
        let gp = weights.evaluate(&plus);
        let gm = weights.evaluate(&minus);
        for i in 0..p {
            for o in 0..out {
                let fd = (gp[i * out + o] - gm[i * out + o]) / (2.0 * h);
                let ad = jac[(d * p + i) * out + o] as f64;
                worst = worst.max((fd - ad).abs());
                size = size.max(fd.abs());
            }
        }
    }
    assert!(size > 1e-3, "the field should vary");
    assert!(
        worst <= 1e-4 * size,
        "{activation:?}: Jacobian off by {worst:e} (largest entry {size:e})"
    );
}

#[test]
fn elu_jacobian_matches_finite_differences() {
    check(Activation::Elu);
}

#[test]
fn siren_jacobian_matches_finite_differences() {
    check(Activation::Siren { omega0: 30.0 });
}
