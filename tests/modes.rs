//! Sparse shift-invert eigensolver and eigenmode subspaces against dense truth, with the
//! span, equivariance, heterogeneity and bad-input properties they must have.

mod common;
use common::Rng;
use faer::Mat;
use romflex::fem::{Material, MaterialField};
use romflex::mesh::{TetMesh, generate};
use romflex::sim::MassKind;
use romflex::subspace::cache::{CacheFormat, compute_modes_cached};
use romflex::subspace::{ModeKind, ModeOptions, Subspace, compute_modes};

const MAT: Material = Material {
    youngs: 1e5,
    poisson: 0.35,
    density: 1000.0,
};

fn jittered(cells: [usize; 3]) -> TetMesh {
    let mut m = generate::box_mesh([1.0, 0.5, 0.3], cells).unwrap();
    let mut rng = Rng(5);
    let h = 0.12 / cells[0] as f64;
    m.map_vertices(|p| {
        [
            p[0] + h * rng.sym(),
            p[1] + h * rng.sym(),
            p[2] + h * rng.sym(),
        ]
    });
    m
}

fn uniform(mesh: &TetMesh) -> MaterialField {
    MaterialField::uniform(MAT, mesh.num_tets())
}

/// Dense generalized eigendecomposition of A x = λ B x via L⁻¹AL⁻ᵀ, B = LLᵀ (dense Cholesky).
fn dense_eigen(a: &Mat<f64>, b: &Mat<f64>) -> (Vec<f64>, Mat<f64>) {
    use faer::linalg::triangular_solve::{
        solve_lower_triangular_in_place, solve_upper_triangular_in_place,
    };
    let n = b.nrows();
    let l = b.llt(faer::Side::Lower).unwrap().L().to_owned();
    let mut x = a.clone();
    solve_lower_triangular_in_place(l.as_ref(), x.as_mut(), faer::Par::Seq);
    let mut c = x.transpose().to_owned();
    solve_lower_triangular_in_place(l.as_ref(), c.as_mut(), faer::Par::Seq);
    let c = Mat::<f64>::from_fn(n, n, |i, j| 0.5 * (c[(i, j)] + c[(j, i)]));
    let e = c.self_adjoint_eigen(faer::Side::Lower).unwrap();
    let vals: Vec<f64> = (0..n).map(|i| e.S()[i]).collect();
    // Back to x = L⁻ᵀ y (B-orthonormal).
    let mut vecs = e.U().to_owned();
    solve_upper_triangular_in_place(l.transpose(), vecs.as_mut(), faer::Par::Seq);
    (vals, vecs)
}

fn diagonal(b: &[f64]) -> Mat<f64> {
    Mat::from_fn(b.len(), b.len(), |i, j| if i == j { b[i] } else { 0.0 })
}

/// sin of the largest principal angle between span(X) and span(Y), both B-orthonormal.
fn subspace_distance(x: &Mat<f64>, y: &Mat<f64>, b: &Mat<f64>) -> f64 {
    // ‖(I − Y Yᵀ B) X‖_B for B-orthonormal columns = sin θ_max bound (Frobenius over columns).
    let r = x - y * (y.transpose() * b * x);
    let g = r.transpose() * b * &r;
    (0..g.ncols())
        .map(|j| g[(j, j)].max(0.0).sqrt())
        .fold(0.0, f64::max)
}

/// Groups eigenvalue indices into clusters separated by relative gaps > 1e-6.
fn clusters(vals: &[f64], scale: f64) -> Vec<std::ops::Range<usize>> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=vals.len() {
        if i == vals.len() || (vals[i] - vals[i - 1]) > 1e-6 * vals[i].abs().max(scale) {
            out.push(start..i);
            start = i;
        }
    }
    out
}

fn check_against_dense(kind: ModeKind, mesh: &TetMesh, pinned: Option<Vec<bool>>, count: usize) {
    check_against_dense_with(kind, mesh, pinned, count, MassKind::Lumped);
}

fn check_against_dense_with(
    kind: ModeKind,
    mesh: &TetMesh,
    pinned: Option<Vec<bool>>,
    count: usize,
    mass_kind: MassKind,
) {
    let mats = uniform(mesh);
    let modes = compute_modes(
        mesh,
        &mats,
        &ModeOptions {
            kind,
            mass: mass_kind,
            count,
            pinned: pinned.clone(),
            rig: None,
        },
    )
    .unwrap();
    // The same operators, densely.
    let geom = std::sync::Arc::new(romflex::fem::ElementGeometry::new(mesh).unwrap());
    let masses = romflex::fem::mass::lumped_vertex_masses(mesh, &geom, &mats.density());
    let pattern = romflex::linalg::Pattern::new(&mesh.tets, modes.dofs.clone());
    let k = romflex::fem::stiffness_matrix(mesh, geom.clone(), mats.lame(), &pattern);
    let lumped: Vec<f64> = match kind {
        ModeKind::Displacement => modes
            .dofs
            .free_vertices
            .iter()
            .flat_map(|&v| [masses[v as usize]; 3])
            .collect(),
        ModeKind::Skinning => modes
            .dofs
            .free_vertices
            .iter()
            .map(|&v| masses[v as usize])
            .collect(),
    };
    let density = mats.density();
    let (a, b): (Mat<f64>, Mat<f64>) = match (kind, mass_kind) {
        (_, MassKind::Lumped) => (
            match kind {
                ModeKind::Displacement => k.to_dense(),
                ModeKind::Skinning => k.block_traces().to_dense(),
            },
            diagonal(&lumped),
        ),
        (ModeKind::Displacement, MassKind::Consistent) => (
            k.to_dense(),
            romflex::fem::mass::consistent_mass(&pattern, &geom, &density).to_dense(),
        ),
        (ModeKind::Skinning, MassKind::Consistent) => {
            // The scalar consistent mass ρV/20 (1 + δ_ab), assembled densely here.
            let free: std::collections::HashMap<u32, usize> = modes
                .dofs
                .free_vertices
                .iter()
                .enumerate()
                .map(|(i, &v)| (v, i))
                .collect();
            let mut m = Mat::<f64>::zeros(free.len(), free.len());
            for (t, tet) in mesh.tets.iter().enumerate() {
                let c = density[t] * geom.volume[t] / 20.0;
                for a in 0..4 {
                    for b in 0..4 {
                        if let (Some(&i), Some(&j)) = (free.get(&tet[a]), free.get(&tet[b])) {
                            m[(i, j)] += if a == b { 2.0 * c } else { c };
                        }
                    }
                }
            }
            (k.block_traces().to_dense(), m)
        }
    };
    assert!(a.nrows() <= 2100, "dense comparison only on small problems");
    let (dv, dx) = dense_eigen(&a, &b);
    let scale = dv
        .iter()
        .copied()
        .find(|&v| v > 1e-8 * dv[dv.len() - 1])
        .unwrap();
    let p = &modes.pairs;
    for j in 0..count {
        let err = (p.values[j] - dv[j]).abs() / dv[j].abs().max(scale);
        assert!(
            err <= 1e-10,
            "{kind:?} eigenvalue {j}: {} vs dense {} (rel. err {err:e})",
            p.values[j],
            dv[j]
        );
        assert!(
            p.residuals[j] <= 1e-10,
            "{kind:?} residual {j} = {:e}",
            p.residuals[j]
        );
    }
    // Eigenspaces, cluster by cluster (a cluster cut by `count` is skipped).
    for c in clusters(&dv[..count + 1], scale) {
        if c.end > count {
            continue;
        }
        let xs = Mat::<f64>::from_fn(a.nrows(), c.len(), |i, j| p.vectors[(i, c.start + j)]);
        let ys = Mat::<f64>::from_fn(a.nrows(), c.len(), |i, j| dx[(i, c.start + j)]);
        let d = subspace_distance(&xs, &ys, &b);
        assert!(d <= 1e-8, "{kind:?} eigenspace {c:?}: distance {d:e}");
    }
    // B-orthonormality.
    let g = p.vectors.transpose() * &b * &p.vectors;
    for i in 0..count {
        for j in 0..count {
            assert!((g[(i, j)] - if i == j { 1.0 } else { 0.0 }).abs() < 1e-10);
        }
    }
}

#[test]
fn consistent_mass_modes_match_dense() {
    let mesh = jittered([6, 3, 3]);
    let pinned: Vec<bool> = mesh.vertices.iter().map(|p| p[0] < 0.02).collect();
    check_against_dense_with(
        ModeKind::Displacement,
        &mesh,
        None,
        16,
        MassKind::Consistent,
    );
    check_against_dense_with(
        ModeKind::Displacement,
        &mesh,
        Some(pinned.clone()),
        16,
        MassKind::Consistent,
    );
    check_against_dense_with(
        ModeKind::Skinning,
        &jittered([8, 4, 3]),
        None,
        16,
        MassKind::Consistent,
    );
    check_against_dense_with(
        ModeKind::Skinning,
        &mesh,
        Some(pinned),
        8,
        MassKind::Consistent,
    );
    // The dense path (≤ 64 DOFs).
    check_against_dense_with(
        ModeKind::Skinning,
        &generate::box_mesh([1.0, 1.0, 1.0], [2, 2, 2]).unwrap(),
        None,
        6,
        MassKind::Consistent,
    );
}

#[test]
fn displacement_modes_match_dense_unpinned_and_pinned() {
    let mesh = jittered([6, 3, 3]);
    check_against_dense(ModeKind::Displacement, &mesh, None, 16);
    let pinned: Vec<bool> = mesh.vertices.iter().map(|p| p[0] < 0.02).collect();
    check_against_dense(ModeKind::Displacement, &mesh, Some(pinned), 16);
    let mesh = generate::box_mesh([1.0, 1.0, 1.0], [4, 4, 4]).unwrap();
    check_against_dense(ModeKind::Displacement, &mesh, None, 20);
}

#[test]
fn skinning_modes_match_dense() {
    check_against_dense(ModeKind::Skinning, &jittered([8, 4, 3]), None, 16);
    // A cube has repeated eigenvalues: eigenspaces, not vectors, are compared.
    check_against_dense(
        ModeKind::Skinning,
        &generate::box_mesh([1.0, 1.0, 1.0], [6, 6, 6]).unwrap(),
        None,
        12,
    );
    // Triple eigenvalues up to the 16th mode: a single-vector Krylov method can miss a copy.
    check_against_dense(
        ModeKind::Skinning,
        &generate::box_mesh([1.0, 1.0, 1.0], [10, 10, 10]).unwrap(),
        None,
        16,
    );
}

#[test]
fn rigid_modes_show_up_as_zero_eigenvalues() {
    let mesh = jittered([6, 3, 3]);
    let m = compute_modes(
        &mesh,
        &uniform(&mesh),
        &ModeOptions {
            kind: ModeKind::Displacement,
            mass: MassKind::Lumped,
            count: 10,
            pinned: None,
            rig: None,
        },
    )
    .unwrap();
    let v = &m.pairs.values;
    for j in 0..6 {
        assert!(v[j].abs() < 1e-9 * v[6], "mode {j}: {}", v[j]);
    }
    assert!(v[6] > 0.0);
    let s = compute_modes(
        &mesh,
        &uniform(&mesh),
        &ModeOptions {
            kind: ModeKind::Skinning,
            mass: MassKind::Lumped,
            count: 4,
            pinned: None,
            rig: None,
        },
    )
    .unwrap();
    assert!(s.pairs.values[0].abs() < 1e-9 * s.pairs.values[1]);
}

fn residual_after_projection(b: &Mat<f64>, u: &[f64]) -> f64 {
    // Least squares min ‖B z − u‖ via normal equations with a pseudo-inverse (dense, small).
    let btb = b.transpose() * b;
    let ucol = faer::Col::<f64>::from_fn(u.len(), |i| u[i]);
    let btu = b.transpose() * &ucol;
    let e = btb.self_adjoint_eigen(faer::Side::Lower).unwrap();
    let smax = (0..btb.nrows()).map(|i| e.S()[i]).fold(0.0, f64::max);
    let mut z = faer::Col::<f64>::zeros(btb.nrows());
    for i in 0..btb.nrows() {
        if e.S()[i] > 1e-12 * smax {
            let c: f64 = (0..btb.nrows())
                .map(|r| e.U()[(r, i)] * btu[r])
                .sum::<f64>()
                / e.S()[i];
            for r in 0..btb.nrows() {
                z[r] += c * e.U()[(r, i)];
            }
        }
    }
    let bz = b * &z;
    let num: f64 = (0..u.len())
        .map(|i| (bz[i] - u[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    num / u.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[test]
fn skinning_spans_affine_maps_and_rotations_displacement_modes_do_not() {
    let mesh = jittered([6, 3, 3]);
    let mats = uniform(&mesh);
    let sk = compute_modes(
        &mesh,
        &mats,
        &ModeOptions {
            kind: ModeKind::Skinning,
            mass: MassKind::Lumped,
            count: 16,
            pinned: None,
            rig: None,
        },
    )
    .unwrap();
    let basis = sk.skinning_basis(&mesh).to_dense();
    let r = common::rotation([0.2, 1.0, -0.4], 1.3);
    let rot: Vec<f64> = mesh
        .vertices
        .iter()
        .flat_map(|p| {
            let q = r * nalgebra::Vector3::from(*p);
            [q[0] - p[0], q[1] - p[1], q[2] - p[2]]
        })
        .collect();
    let mut rng = Rng(1);
    let a = nalgebra::Matrix3::from_fn(|_, _| rng.sym());
    let affine: Vec<f64> = mesh
        .vertices
        .iter()
        .flat_map(|p| {
            let q = a * nalgebra::Vector3::from(*p);
            [q[0] + 0.3, q[1] - 0.1, q[2] + 0.7]
        })
        .collect();
    assert!(residual_after_projection(&basis, &rot) < 1e-10);
    assert!(residual_after_projection(&basis, &affine) < 1e-10);

    let dm = compute_modes(
        &mesh,
        &mats,
        &ModeOptions {
            kind: ModeKind::Displacement,
            mass: MassKind::Lumped,
            count: 16,
            pinned: None,
            rig: None,
        },
    )
    .unwrap();
    let dbasis = dm.displacement_basis(mesh.num_vertices()).to_dense();
    let res = residual_after_projection(&dbasis, &rot);
    assert!(
        res > 1e-3,
        "16 displacement modes should not contain a finite rotation (residual {res:e})"
    );
}

#[test]
fn rotating_the_rest_mesh_rotates_the_modes() {
    let mesh = jittered([6, 3, 2]);
    let r = common::rotation([1.0, 0.5, 0.2], 0.9);
    let mut rotated = mesh.clone();
    rotated.map_vertices(|p| (r * nalgebra::Vector3::from(p)).into());
    let mats = uniform(&mesh);
    let opts = ModeOptions {
        kind: ModeKind::Skinning,
        mass: MassKind::Lumped,
        count: 10,
        pinned: None,
        rig: None,
    };
    let (a, b) = (
        compute_modes(&mesh, &mats, &opts).unwrap(),
        compute_modes(&rotated, &mats, &opts).unwrap(),
    );
    let masses = romflex::fem::mass::lumped_vertex_masses(
        &mesh,
        &romflex::fem::ElementGeometry::new(&mesh).unwrap(),
        &mats.density(),
    );
    for j in 0..10 {
        assert!((a.pairs.values[j] - b.pairs.values[j]).abs() <= 1e-9 * a.pairs.values[9]);
    }
    // Weights unchanged (as spaces, cluster by cluster; signs and rotations within a cluster are free).
    for c in clusters(&a.pairs.values, a.pairs.values[9]) {
        let xa = Mat::<f64>::from_fn(mesh.num_vertices(), c.len(), |i, j| {
            a.pairs.vectors[(i, c.start + j)]
        });
        let xb = Mat::<f64>::from_fn(mesh.num_vertices(), c.len(), |i, j| {
            b.pairs.vectors[(i, c.start + j)]
        });
        assert!(
            subspace_distance(&xa, &xb, &diagonal(&masses)) < 1e-8,
            "cluster {c:?}"
        );
    }
    // Displacement modes rotate: span(R U) = span(U').
    let opts = ModeOptions {
        kind: ModeKind::Displacement,
        mass: MassKind::Lumped,
        count: 12,
        pinned: None,
        rig: None,
    };
    let (a, b) = (
        compute_modes(&mesh, &mats, &opts).unwrap(),
        compute_modes(&rotated, &mats, &opts).unwrap(),
    );
    let n = mesh.num_vertices();
    let m3: Vec<f64> = masses.iter().flat_map(|m| [*m; 3]).collect();
    let ru = Mat::<f64>::from_fn(3 * n, 12, |i, j| {
        let v = i / 3;
        let col = nalgebra::Vector3::new(
            a.pairs.vectors[(3 * v, j)],
            a.pairs.vectors[(3 * v + 1, j)],
            a.pairs.vectors[(3 * v + 2, j)],
        );
        (r * col)[i % 3]
    });
    for c in clusters(&a.pairs.values, a.pairs.values[11]) {
        let xa = Mat::<f64>::from_fn(3 * n, c.len(), |i, j| ru[(i, c.start + j)]);
        let xb = Mat::<f64>::from_fn(3 * n, c.len(), |i, j| b.pairs.vectors[(i, c.start + j)]);
        assert!(
            subspace_distance(&xa, &xb, &diagonal(&m3)) < 1e-8,
            "displacement cluster {c:?}"
        );
    }
}

#[test]
fn stiff_inclusion_keeps_residuals_small_and_weights_flat_inside() {
    let mesh = generate::box_mesh([2.0, 0.5, 0.5], [16, 4, 4]).unwrap();
    let mut mats = uniform(&mesh);
    let mut stiff = vec![false; mesh.num_vertices()];
    for t in 0..mesh.num_tets() {
        let c: Vec<f64> = (0..3)
            .map(|d| mesh.tet_corners(t).iter().map(|p| p[d]).sum::<f64>() / 4.0)
            .collect();
        if (0.75..1.25).contains(&c[0]) {
            mats.materials[t].youngs *= 1e5;
            for &v in &mesh.tets[t] {
                stiff[v as usize] = true;
            }
        }
    }
    let m = compute_modes(
        &mesh,
        &mats,
        &ModeOptions {
            kind: ModeKind::Skinning,
            mass: MassKind::Lumped,
            count: 16,
            pinned: None,
            rig: None,
        },
    )
    .unwrap();
    for (j, r) in m.pairs.residuals.iter().enumerate() {
        assert!(*r <= 1e-10, "mode {j}: residual {r:e}");
    }
    let spread = |j: usize, sel: &dyn Fn(usize) -> bool| {
        let w: Vec<f64> = (0..mesh.num_vertices())
            .filter(|&v| sel(v))
            .map(|v| m.pairs.vectors[(v, j)])
            .collect();
        w.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - w.iter().copied().fold(f64::INFINITY, f64::min)
    };
    for j in 1..6 {
        let inside = spread(j, &|v| stiff[v]);
        let all = spread(j, &|_| true);
        assert!(
            inside <= 1e-2 * all,
            "mode {j}: weight range {inside:e} on the stiff part vs {all:e} overall"
        );
    }
}

#[test]
fn bad_parameters_are_clear_errors() {
    let mesh = generate::box_mesh([1.0, 1.0, 1.0], [2, 2, 2]).unwrap();
    let ok = uniform(&mesh);
    let run = |mats: &MaterialField, count: usize| {
        compute_modes(
            &mesh,
            mats,
            &ModeOptions {
                kind: ModeKind::Skinning,
                mass: MassKind::Lumped,
                count,
                pinned: None,
                rig: None,
            },
        )
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default()
    };
    assert!(
        run(&ok, 100).contains("only 27 degrees of freedom"),
        "{}",
        run(&ok, 100)
    );
    assert!(run(&ok, 0).contains("modes"));
    for (field, bad) in [
        ("density", 0.0),
        ("youngs", -1.0),
        ("poisson", 0.5),
        ("poisson", -1.0),
    ] {
        let mut m = ok.clone();
        let mat = &mut m.materials[3];
        match field {
            "density" => mat.density = bad,
            "youngs" => mat.youngs = bad,
            _ => mat.poisson = bad,
        }
        let e = run(&m, 4);
        assert!(e.contains(field) && e.contains("tet 3"), "{field}: {e}");
    }
}

#[test]
fn rig_orthogonal_skinning_modes_satisfy_the_constraint_and_match_dense() {
    use romflex::subspace::RigOrthogonality;
    let mesh = jittered([6, 3, 3]);
    let n = mesh.num_vertices();
    let mats = uniform(&mesh);
    let geom = romflex::fem::ElementGeometry::new(&mesh).unwrap();
    let masses = romflex::fem::mass::lumped_vertex_masses(&mesh, &geom, &mats.density());
    let mut rng = Rng(4);
    for leak in [
        vec![1.0; n],
        (0..n).map(|_| 0.6 + 0.4 * rng.sym()).collect::<Vec<f64>>(),
    ] {
        let rig = RigOrthogonality {
            handle_weights: Mat::<f64>::from_fn(n, 1, |_, _| 1.0),
            leak_weight: leak.clone(),
        };
        let count = 8;
        // The constrained problem is solved with the lumped mass only: a clear refusal.
        let err = compute_modes(
            &mesh,
            &mats,
            &ModeOptions {
                kind: ModeKind::Skinning,
                mass: MassKind::Consistent,
                count,
                pinned: None,
                rig: Some(rig.clone()),
            },
        )
        .err()
        .expect("a rig with a consistent mass is refused");
        assert!(err.to_string().contains("consistent mass"), "{err}");
        let m = compute_modes(
            &mesh,
            &mats,
            &ModeOptions {
                kind: ModeKind::Skinning,
                mass: MassKind::Lumped,
                count,
                pinned: None,
                rig: Some(rig),
            },
        )
        .unwrap();
        // ‖JᵀMDB‖ / (‖JᵀMD‖‖B‖) for the single affine handle J_i = X̄_iᵀ ⊗ I₃.
        let b = m.skinning_basis(&mesh).to_dense();
        let j = Mat::<f64>::from_fn(3 * n, 12, |row, col| {
            let (i, r) = (row / 3, row % 3);
            let (c, rr) = (col / 3, col % 3);
            let p = mesh.vertices[i];
            if r == rr {
                [p[0], p[1], p[2], 1.0][c]
            } else {
                0.0
            }
        });
        let md: Vec<f64> = (0..3 * n)
            .map(|row| masses[row / 3] * leak[row / 3])
            .collect();
        let jtmd = Mat::<f64>::from_fn(12, 3 * n, |r, c| j[(c, r)] * md[c]);
        let prod = &jtmd * &b;
        let ratio = prod.norm_l2() / (jtmd.norm_l2() * b.norm_l2());
        assert!(ratio <= 1e-12, "‖JᵀMDB‖ / (‖JᵀMD‖‖B‖) = {ratio:e}");

        // Dense truth: eigenvalues of P M^{-1/2} H M^{-1/2} P, P projecting out M^{-1/2} C.
        let pattern =
            romflex::linalg::Pattern::new(&mesh.tets, romflex::linalg::DofMap::all_free(n));
        let h = romflex::fem::stiffness_matrix(
            &mesh,
            std::sync::Arc::new(geom.clone()),
            mats.lame(),
            &pattern,
        )
        .block_traces()
        .to_dense();
        let s: Vec<f64> = masses.iter().map(|x| 1.0 / x.sqrt()).collect();
        let c = Mat::<f64>::from_fn(n, 10, |i, col| {
            let p = mesh.vertices[i];
            let xh = [p[0], p[1], p[2], 1.0];
            let pairs: Vec<(usize, usize)> =
                (0..4).flat_map(|a| (a..4).map(move |b| (a, b))).collect();
            let (a, bb) = pairs[col];
            masses[i] * leak[i] * xh[a] * xh[bb] * s[i]
        });
        let u = c.thin_svd().unwrap();
        let proj = Mat::<f64>::from_fn(n, n, |r, k| {
            let uu: f64 = (0..10).map(|q| u.U()[(r, q)] * u.U()[(k, q)]).sum();
            f64::from(u8::from(r == k)) - uu
        });
        let hs = Mat::<f64>::from_fn(n, n, |r, k| s[r] * h[(r, k)] * s[k]);
        let e = (&proj * &hs * &proj)
            .self_adjoint_eigen(faer::Side::Lower)
            .unwrap();
        let dense: Vec<f64> = (10..10 + count).map(|i| e.S()[i]).collect();
        for k in 0..count {
            let rel = (m.pairs.values[k] - dense[k]).abs() / dense[k];
            assert!(
                rel <= 1e-10,
                "constrained eigenvalue {k}: {} vs dense {} ({rel:e})",
                m.pairs.values[k],
                dense[k]
            );
        }
        assert!(
            m.pairs.values[0] > 1e-6 * m.pairs.values[count - 1],
            "the constraint removes the constant mode"
        );
    }
}

#[test]
fn rig_orthogonal_displacement_modes_satisfy_the_constraint_and_match_dense() {
    // The free vibrations of complementary dynamics: K u = λ M u with Jᵀ M D u = 0, for a
    // two-bone rig (weights 1 − x̂ and x̂ along the bar) and a varying leak weight D.
    use romflex::subspace::RigOrthogonality;
    let mesh = jittered([6, 3, 3]);
    let n = mesh.num_vertices();
    let mats = uniform(&mesh);
    let geom = romflex::fem::ElementGeometry::new(&mesh).unwrap();
    let masses = romflex::fem::mass::lumped_vertex_masses(&mesh, &geom, &mats.density());
    let mut rng = Rng(9);
    let leak: Vec<f64> = (0..n).map(|_| 0.6 + 0.4 * rng.sym()).collect();
    let along = |i: usize| mesh.vertices[i][0];
    let weights = Mat::<f64>::from_fn(n, 2, |i, k| if k == 0 { 1.0 - along(i) } else { along(i) });
    let count = 8;
    let m = compute_modes(
        &mesh,
        &mats,
        &ModeOptions {
            kind: ModeKind::Displacement,
            mass: MassKind::Lumped,
            count,
            pinned: None,
            rig: Some(RigOrthogonality {
                handle_weights: weights.clone(),
                leak_weight: leak.clone(),
            }),
        },
    )
    .unwrap();
    // J (3n × 24): u_i = Σ_k w_ik T_k [X_i; 1], written out here independently of the crate.
    let j = Mat::<f64>::from_fn(3 * n, 24, |row, col| {
        let (i, r) = (row / 3, row % 3);
        let (k, rr, c) = (col / 12, (col % 12) / 4, col % 4);
        let p = mesh.vertices[i];
        if r == rr {
            weights[(i, k)] * [p[0], p[1], p[2], 1.0][c]
        } else {
            0.0
        }
    });
    let md: Vec<f64> = (0..3 * n)
        .map(|row| masses[row / 3] * leak[row / 3])
        .collect();
    let jtmd = Mat::<f64>::from_fn(24, 3 * n, |r, c| j[(c, r)] * md[c]);
    let b = m.displacement_basis(n).columns;
    let ratio = (&jtmd * &b).norm_l2() / (jtmd.norm_l2() * b.norm_l2());
    // Measured (2026-12-24): 1.3e-14; the skinning twin's bound, at the solver's 1e-12.
    assert!(ratio <= 1e-12, "‖JᵀMDB‖ / (‖JᵀMD‖‖B‖) = {ratio:e}");

    // Dense truth: the eigenvalues of P M^{-1/2} K M^{-1/2} P, P projecting out M^{-1/2} D M J
    // (of rank 21 here: the two bones' affine maps share x).
    let pattern = romflex::linalg::Pattern::new(&mesh.tets, romflex::linalg::DofMap::all_free(n));
    let k = romflex::fem::stiffness_matrix(
        &mesh,
        std::sync::Arc::new(geom.clone()),
        mats.lame(),
        &pattern,
    )
    .to_dense();
    let s: Vec<f64> = (0..3 * n).map(|row| 1.0 / masses[row / 3].sqrt()).collect();
    let c = Mat::<f64>::from_fn(3 * n, 24, |row, col| s[row] * md[row] * j[(row, col)]);
    let svd = c.thin_svd().unwrap();
    let sv: Vec<f64> = (0..24).map(|q| svd.S()[q]).collect();
    let rank = sv.iter().filter(|&&x| x > 1e-10 * sv[0]).count();
    assert_eq!(rank, 21);
    let u = svd.U();
    let proj = Mat::<f64>::from_fn(3 * n, 3 * n, |r, q| {
        let uu: f64 = (0..rank).map(|a| u[(r, a)] * u[(q, a)]).sum();
        f64::from(u8::from(r == q)) - uu
    });
    let ks = Mat::<f64>::from_fn(3 * n, 3 * n, |r, q| s[r] * k[(r, q)] * s[q]);
    let e = (&proj * &ks * &proj)
        .self_adjoint_eigen(faer::Side::Lower)
        .unwrap();
    for q in 0..count {
        let dense = e.S()[rank + q];
        let rel = (m.pairs.values[q] - dense).abs() / dense;
        // Measured: at most 3e-14.
        assert!(
            rel <= 1e-10,
            "constrained eigenvalue {q}: {} vs dense {dense} ({rel:e})",
            m.pairs.values[q]
        );
    }
    // The rig's affine maps (rigid motions among them) are constrained out: no zero mode left.
    assert!(m.pairs.values[0] > 1e-3 * m.pairs.values[count - 1]);
}

#[test]
fn cached_modes_are_read_not_recomputed_and_bit_identical() {
    cached_modes_round_trip(CacheFormat::Native);
}

#[cfg(feature = "hdf5")]
#[test]
fn hdf5_cached_modes_are_read_not_recomputed_and_bit_identical() {
    cached_modes_round_trip(CacheFormat::H5);
}

fn cached_modes_round_trip(format: CacheFormat) {
    use romflex::subspace::cache::{cache_file, cache_key, load_modes};
    let dir = std::env::temp_dir().join(format!("romflex-cache-{format:?}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mesh = jittered([5, 3, 2]);
    let mats = uniform(&mesh);
    for kind in [ModeKind::Skinning, ModeKind::Displacement] {
        let pinned = (kind == ModeKind::Displacement)
            .then(|| mesh.vertices.iter().map(|p| p[0] < 0.02).collect());
        let opts = ModeOptions {
            kind,
            mass: MassKind::Lumped,
            count: 6,
            pinned,
            rig: None,
        };
        let (a, hit_a) = compute_modes_cached(&mesh, &mats, &opts, &dir, format).unwrap();
        let (b, hit_b) = compute_modes_cached(&mesh, &mats, &opts, &dir, format).unwrap();
        assert!(!hit_a && hit_b, "second call must come from the cache");
        assert_eq!(b.pairs.eigensolve_s, 0.0, "a cache hit does no eigensolve");
        assert!(
            a.pairs
                .values
                .iter()
                .zip(&b.pairs.values)
                .all(|(x, y)| x.to_bits() == y.to_bits())
        );
        for j in 0..6 {
            for i in 0..a.pairs.vectors.nrows() {
                assert_eq!(
                    a.pairs.vectors[(i, j)].to_bits(),
                    b.pairs.vectors[(i, j)].to_bits()
                );
            }
        }
        assert_eq!(a.dofs.free_vertices, b.dofs.free_vertices);
        // Any change to the inputs changes the key.
        let mut other = mats.clone();
        other.materials[0].density *= 2.0;
        assert_ne!(
            cache_key(&mesh, &mats, &opts),
            cache_key(&mesh, &other, &opts)
        );
        let (_, hit_c) = compute_modes_cached(&mesh, &other, &opts, &dir, format).unwrap();
        assert!(!hit_c);
        // A damaged entry is an error when read directly and is recomputed through the cache.
        let file = cache_file(&dir, &cache_key(&mesh, &mats, &opts), format);
        let bytes = std::fs::read(&file).unwrap();
        std::fs::write(&file, &bytes[..bytes.len() / 2]).unwrap();
        let e = load_modes(&file, mesh.num_vertices())
            .err()
            .unwrap()
            .to_string();
        if format == CacheFormat::Native {
            assert!(e.contains("byte") && e.contains("ended early"), "{e}");
        }
        let (_, hit_d) = compute_modes_cached(&mesh, &mats, &opts, &dir, format).unwrap();
        assert!(!hit_d);
        assert!(
            compute_modes_cached(&mesh, &mats, &opts, &dir, format)
                .unwrap()
                .1
        );
    }
}
