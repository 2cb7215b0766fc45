//! Pieces of the reduced integrator against independent truths: the fast polar rotations
//! against the SVD, reduced operators against dense products, clusters' invariants.

mod common;
use common::Rng;
use nalgebra::Matrix3;
use romflex::cubature::{Clusters, KMeansOptions, cluster_tets};
use romflex::fem::ElementGeometry;
use romflex::fem::operators::arap_laplacian;
use romflex::linalg::small::{polar_rotation, polar_rotation_near, signed_svd};
use romflex::mesh::generate;
use romflex::subspace::{DenseBasis, SkinningBasis, Subspace};
use std::sync::Arc;

fn random_matrix(rng: &mut Rng, spread: f64) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| f64::from(u8::from(i == j)) + spread * rng.sym())
}

#[test]
fn polar_rotations_match_the_svd() {
    let mut rng = Rng(7);
    for case in 0..2000 {
        let spread = [0.05, 0.5, 2.0][case % 3];
        let f = common::rotation([rng.sym(), rng.sym(), rng.sym() + 0.1], 3.0 * rng.sym())
            * random_matrix(&mut rng, spread);
        let s = signed_svd(&f).unwrap();
        let want = s.u * s.v.transpose();
        let got = polar_rotation(&f).unwrap();
        assert!(
            (got - want).norm() <= 1e-10,
            "case {case}: {}",
            (got - want).norm()
        );
        assert!((got.determinant() - 1.0).abs() < 1e-12);
        // From a nearby and from a far guess (the far one falls back).
        let near = common::rotation([1.0, 0.0, 0.0], 0.01) * want;
        let far = common::rotation([0.0, 1.0, 0.0], 3.0) * want;
        for guess in [near, far, Matrix3::identity()] {
            let r = polar_rotation_near(&f, &guess).unwrap();
            assert!(
                (r - want).norm() <= 1e-9,
                "case {case}: {}",
                (r - want).norm()
            );
        }
    }
    // Inverted and degenerate F still give proper rotations; NaN is reported.
    let inverted = Matrix3::new(-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
    let r = polar_rotation(&inverted).unwrap();
    assert!((r.determinant() - 1.0).abs() < 1e-12);
    let flat = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0);
    assert!((polar_rotation(&flat).unwrap().determinant() - 1.0).abs() < 1e-12);
    assert!(polar_rotation(&Matrix3::from_element(f64::NAN)).is_none());
}

#[test]
fn reduced_operators_match_dense_products() {
    let mesh = generate::box_mesh([1.0, 0.4, 0.3], [5, 3, 2]).unwrap();
    let n = mesh.num_vertices();
    let mut rng = Rng(3);
    let w = faer::Mat::<f64>::from_fn(n, 3, |_, _| rng.sym());
    let skin = SkinningBasis::new(mesh.vertices.clone(), &w);
    let dense = DenseBasis {
        columns: faer::Mat::<f64>::from_fn(3 * n, 7, |_, _| rng.sym()),
    };
    let geom = Arc::new(ElementGeometry::new(&mesh).unwrap());
    let mu: Vec<f64> = (0..mesh.num_tets()).map(|t| 1.0 + (t % 5) as f64).collect();
    let l = arap_laplacian(&mesh, &geom, &mu);
    let ld = l.to_dense();
    // L ⊗ I₃ densely.
    let big = faer::Mat::<f64>::from_fn(3 * n, 3 * n, |i, j| {
        if i % 3 == j % 3 {
            ld[(i / 3, j / 3)]
        } else {
            0.0
        }
    });
    for basis in [&skin as &dyn Subspace, &dense] {
        let b = basis.to_dense();
        let want = b.transpose() * &big * &b;
        let got = basis.project_vertex_operator(l.as_ref());
        let err = (&got - &want).norm_max() / want.norm_max();
        assert!(err <= 1e-12, "projection error {err:e}");
        let z: Vec<f64> = (0..basis.dim()).map(|_| rng.sym()).collect();
        let u = basis.apply(&z);
        let u_dense = &b * faer::ColRef::from_slice(&z);
        for i in 0..3 * n {
            assert!((u[i] - u_dense[i]).abs() <= 1e-12);
        }
        let f: Vec<f64> = (0..3 * n).map(|_| rng.sym()).collect();
        let bt = basis.apply_transpose(&f);
        let bt_dense = b.transpose() * faer::ColRef::from_slice(&f);
        for j in 0..basis.dim() {
            assert!((bt[j] - bt_dense[j]).abs() <= 1e-11);
        }
    }
    // The ARAP Laplacian annihilates translations and equals the Hessian of Σ V μ ‖∇u‖².
    let ones = vec![1.0; n];
    let lo = romflex::linalg::assembly::symmetric_mul(l.as_ref(), &ones);
    assert!(lo.iter().all(|v| v.abs() < 1e-10));
}

#[test]
fn clusters_are_connected_cover_every_tet_and_average_to_one() {
    let mesh = generate::box_mesh([1.0, 0.5, 0.5], [10, 5, 5]).unwrap();
    // Features: a smooth field of the rest position.
    let feats: Vec<f64> = mesh
        .vertices
        .iter()
        .flat_map(|p| [p[0] * p[0], (3.0 * p[1]).sin()])
        .collect();
    let volumes: Vec<f64> = (0..mesh.num_tets())
        .map(|t| mesh.signed_volume(t))
        .collect();
    let opts = KMeansOptions {
        count: 20,
        seed: 1,
        max_iters: 100,
    };
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| cluster_tets(&mesh, &volumes, &feats, 2, &opts).unwrap())
    };
    let c = run(2);
    assert_eq!(c, run(1), "k-means must not depend on the thread count");
    assert!(c.count >= 20 && c.count <= mesh.num_tets());
    assert_eq!(
        c.split_connected(&mesh),
        c,
        "already split into connected pieces"
    );
    let (ptr, tets) = c.members();
    assert_eq!(tets.len(), mesh.num_tets());
    assert!(
        (0..c.count).all(|k| ptr[k + 1] > ptr[k]),
        "no empty cluster"
    );
    let g = c.averaging_operator(&volumes).unwrap();
    let ones = g.apply(&vec![1.0; mesh.num_tets()]);
    assert!(ones.iter().all(|v| (v - 1.0).abs() < 1e-12));
    assert_eq!(Clusters::per_tet(mesh.num_tets()).count, mesh.num_tets());
    // Bad input.
    let mut bad = feats.clone();
    bad[5] = f64::NAN;
    assert!(cluster_tets(&mesh, &volumes, &bad, 2, &opts).is_err());
    let too_many = KMeansOptions {
        count: mesh.num_tets() + 1,
        ..opts
    };
    assert!(cluster_tets(&mesh, &volumes, &feats, 2, &too_many).is_err());
}
