//! POD against constructed truth: snapshots built from a known M-orthonormal basis with known
//! amplitudes must give that subspace back, the known captured energies, and the Eckart–Young
//! projection error.

mod common;
use common::Rng;
use faer::Mat;
use romflex::subspace::pod::pod;

#[test]
fn pod_recovers_a_planted_subspace_and_its_energy() {
    let (n3, s, r) = (90, 40, 5);
    let mut rng = Rng(3);
    let mass: Vec<f64> = (0..n3).map(|_| 1.0 + 0.5 * rng.sym()).collect();
    // Planted basis: Gram–Schmidt in the M inner product.
    let mut q = Mat::<f64>::from_fn(n3, r, |_, _| rng.sym());
    for j in 0..r {
        for k in 0..j {
            let c: f64 = (0..n3).map(|i| q[(i, k)] * mass[i] * q[(i, j)]).sum();
            for i in 0..n3 {
                q[(i, j)] -= c * q[(i, k)];
            }
        }
        let nrm: f64 = (0..n3)
            .map(|i| q[(i, j)] * mass[i] * q[(i, j)])
            .sum::<f64>()
            .sqrt();
        for i in 0..n3 {
            q[(i, j)] /= nrm;
        }
    }
    // Snapshots with orthogonal amplitude rows of norms 10, 5, 2, 1, 0.5.
    let scales = [10.0, 5.0, 2.0, 1.0, 0.5];
    let mut amp = Mat::<f64>::from_fn(r, s, |_, _| rng.sym());
    for j in 0..r {
        for k in 0..j {
            let c: f64 = (0..s).map(|t| amp[(k, t)] * amp[(j, t)]).sum();
            for t in 0..s {
                amp[(j, t)] -= c * amp[(k, t)];
            }
        }
        let nrm: f64 = (0..s).map(|t| amp[(j, t)].powi(2)).sum::<f64>().sqrt();
        for t in 0..s {
            amp[(j, t)] /= nrm;
        }
    }
    for j in 0..r {
        for t in 0..s {
            amp[(j, t)] *= scales[j];
        }
    }
    let snaps = &q * &amp;
    let p = pod(&snaps, &mass, 3).unwrap();
    let total: f64 = scales.iter().map(|x| x * x).sum();
    for (k, e) in p.captured_energy.iter().enumerate() {
        let want: f64 = scales[..=k].iter().map(|x| x * x).sum::<f64>() / total;
        assert!(
            (e - want).abs() < 1e-12,
            "captured energy {k}: {e} vs {want}"
        );
    }
    for (k, sv) in p.singular_values.iter().take(r).enumerate() {
        assert!((sv - scales[k]).abs() < 1e-10);
    }
    // The basis spans the planted leading 3 directions and is M-orthonormal.
    let b = &p.basis.columns;
    for j in 0..3 {
        for k in 0..3 {
            let g: f64 = (0..n3).map(|i| b[(i, j)] * mass[i] * b[(i, k)]).sum();
            assert!((g - f64::from(u8::from(j == k))).abs() < 1e-12);
        }
        let mut res: Vec<f64> = (0..n3).map(|i| q[(i, j)]).collect();
        for k in 0..3 {
            let c: f64 = (0..n3).map(|i| b[(i, k)] * mass[i] * q[(i, j)]).sum();
            for i in 0..n3 {
                res[i] -= c * b[(i, k)];
            }
        }
        assert!(
            res.iter()
                .zip(&mass)
                .map(|(v, m)| v * v * m)
                .sum::<f64>()
                .sqrt()
                < 1e-10
        );
    }
    // Eckart–Young: the M-weighted projection error is sqrt(σ₄² + σ₅²).
    let mut err2 = 0.0;
    for t in 0..s {
        let mut res: Vec<f64> = (0..n3).map(|i| snaps[(i, t)]).collect();
        for k in 0..3 {
            let c: f64 = (0..n3).map(|i| b[(i, k)] * mass[i] * snaps[(i, t)]).sum();
            for i in 0..n3 {
                res[i] -= c * b[(i, k)];
            }
        }
        err2 += res.iter().zip(&mass).map(|(v, m)| v * v * m).sum::<f64>();
    }
    assert!((err2.sqrt() - (1.0f64 + 0.25).sqrt()).abs() < 1e-10);
}

#[test]
fn pod_rejects_bad_input() {
    let snaps = Mat::<f64>::from_fn(6, 3, |i, j| (i + j) as f64);
    assert!(
        pod(&snaps, &[1.0; 6], 4)
            .unwrap_err()
            .to_string()
            .contains("1..=3")
    );
    assert!(pod(&snaps, &[1.0; 5], 2).is_err());
    let mut bad = snaps.clone();
    bad[(2, 1)] = f64::NAN;
    assert!(
        pod(&bad, &[1.0; 6], 2)
            .unwrap_err()
            .to_string()
            .contains("non-finite")
    );
    assert!(
        pod(&Mat::<f64>::zeros(6, 3), &[1.0; 6], 2)
            .unwrap_err()
            .to_string()
            .contains("zero")
    );
}

#[test]
fn pod_of_more_snapshots_than_dofs_matches_the_svd() {
    // The method of snapshots takes the smaller Gram matrix: here the DOFs' side (12 < 30).
    let (n3, s, k) = (12, 30, 4);
    let mut rng = Rng(8);
    let mass: Vec<f64> = (0..n3).map(|_| 1.0 + 0.5 * rng.sym()).collect();
    let snaps = Mat::<f64>::from_fn(n3, s, |_, _| rng.sym());
    let p = pod(&snaps, &mass, k).unwrap();
    // Independent truth: the thin SVD of M^{1/2} X.
    let weighted = Mat::<f64>::from_fn(n3, s, |i, j| mass[i].sqrt() * snaps[(i, j)]);
    let svd = weighted.thin_svd().unwrap();
    for j in 0..n3 {
        let want = svd.S()[j];
        assert!(
            (p.singular_values[j] - want).abs() <= 1e-12 * svd.S()[0],
            "σ{j}: {} vs {want}",
            p.singular_values[j]
        );
    }
    let b = &p.basis.columns;
    for j in 0..k {
        for l in 0..k {
            let g: f64 = (0..n3).map(|i| b[(i, j)] * mass[i] * b[(i, l)]).sum();
            assert!(
                (g - f64::from(u8::from(j == l))).abs() < 1e-12,
                "BᵀMB[{j},{l}] = {g}"
            );
        }
        // Column j is ± M^{-1/2} q_j (the singular values are distinct).
        let dot: f64 = (0..n3)
            .map(|i| mass[i].sqrt() * b[(i, j)] * svd.U()[(i, j)])
            .sum();
        assert!(
            (dot.abs() - 1.0).abs() < 1e-10,
            "column {j}: |⟨b, q⟩| = {dot}"
        );
    }
}

#[test]
fn pod_resolves_directions_below_the_gram_matrix_reach() {
    // Amplitudes 1, 1e-3 and 1e-8: the Gram route resolves σ only above ~√ε σ₀, so the third
    // direction is taken by the thin SVD, to ε σ₀.
    let (n3, s) = (30, 12);
    let mut rng = Rng(11);
    let mass = vec![1.0; n3];
    let q = Mat::<f64>::from_fn(n3, 3, |_, _| rng.sym())
        .qr()
        .compute_thin_Q();
    let a = Mat::<f64>::from_fn(s, 3, |_, _| rng.sym())
        .qr()
        .compute_thin_Q();
    let scales = [1.0, 1e-3, 1e-8];
    let amp = Mat::<f64>::from_fn(3, s, |j, t| scales[j] * a[(t, j)]);
    let snaps = &q * &amp;
    let p = pod(&snaps, &mass, 3).unwrap();
    for (j, want) in scales.iter().enumerate() {
        let got = p.singular_values[j];
        assert!((got - want).abs() <= 1e-6 * want, "σ{j}: {got} vs {want}");
    }
    let b = &p.basis.columns;
    let dot: f64 = (0..n3).map(|i| b[(i, 2)] * q[(i, 2)]).sum();
    assert!(
        (dot.abs() - 1.0).abs() < 1e-6,
        "third direction: |⟨b, q⟩| = {dot}"
    );
    // Beyond the snapshots' rank (3) nothing is made up.
    assert!(
        pod(&snaps, &mass, 4)
            .unwrap_err()
            .to_string()
            .contains("rank 3")
    );
}
