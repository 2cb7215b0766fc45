//! Pieces of the reduced integrator against independent truths: the fast polar rotations
//! against the SVD, reduced operators against dense products, clusters' invariants.

mod common;
use common::Rng;
use nalgebra::Matrix3;
use romflex::cubature::{Clusters, KMeansOptions, STIFFNESS_BAND, cluster_tets, stiffness_bands};
use romflex::fem::ElementGeometry;
use romflex::fem::operators::arap_laplacian;
use romflex::linalg::dense::{modal_coordinates, range_inverse};
use romflex::linalg::small::{polar_rotation, polar_rotation_near, signed_svd};
use romflex::mesh::generate;
use romflex::sim::gradient_map::GradientMap;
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
        // From a very near guess (one Newton step, stopped by its error estimate), a nearby
        // and a far guess (the far one falls back).
        let very_near = common::rotation([0.3, 1.0, 0.2], 1e-5) * want;
        let near = common::rotation([1.0, 0.0, 0.0], 0.01) * want;
        let far = common::rotation([0.0, 1.0, 0.0], 3.0) * want;
        for guess in [very_near, near, far, Matrix3::identity()] {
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
    let uniform = vec![1.0; mesh.num_tets()];
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| cluster_tets(&mesh, &volumes, &uniform, &feats, 2, &opts).unwrap())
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
    assert!(cluster_tets(&mesh, &volumes, &uniform, &bad, 2, &opts).is_err());
    let too_many = KMeansOptions {
        count: mesh.num_tets() + 1,
        ..opts
    };
    assert!(cluster_tets(&mesh, &volumes, &uniform, &feats, 2, &too_many).is_err());
    let mut zero = uniform.clone();
    zero[3] = 0.0;
    let e = cluster_tets(&mesh, &volumes, &zero, &feats, 2, &opts).unwrap_err();
    assert!(e.to_string().contains("tet 3"), "{e}");
}

#[test]
fn stiffness_bands_cut_where_a_value_exceeds_ten_times_its_band_floor() {
    let (band, count) = stiffness_bands(&[1.0, 2.0, 10.0, 10.5, 1e3, 5e3, 1e9, 3.0]).unwrap();
    assert_eq!(band, vec![0, 0, 0, 1, 2, 2, 3, 0]);
    assert_eq!(count, 4);
    // A graded material (a factor 1.01 between neighbours, 1 to 9.9e3) is four bands.
    let graded: Vec<f64> = (0..926).map(|i| 1.01f64.powi(i)).collect();
    assert_eq!(stiffness_bands(&graded).unwrap().1, 4);
    assert!(stiffness_bands(&[1.0, f64::NAN]).is_err());
    assert!(stiffness_bands(&[1.0, -1.0]).is_err());
    assert_eq!(STIFFNESS_BAND, 10.0);
}

/// A bar with a small part 1000× stiffer (2 % of the volume, at one end): with the features
/// blind to it (a smooth field of the position that runs straight through the joint), k-means
/// alone mixes it into its soft neighbours, and every cluster it touches would sample one
/// material. Clustered by stiffness band, no cluster mixes the two, the stiff part has clusters
/// of its own, and the clusters are split by volume.
#[test]
fn clusters_never_mix_parts_of_very_different_stiffness() {
    let mesh = generate::box_mesh([1.0, 0.2, 0.2], [50, 4, 4]).unwrap();
    let nt = mesh.num_tets();
    let centroid_x = |t: usize| {
        mesh.tets[t]
            .iter()
            .map(|&v| mesh.vertices[v as usize][0])
            .sum::<f64>()
            / 4.0
    };
    let stiffness: Vec<f64> = (0..nt)
        .map(|t| if centroid_x(t) < 0.02 { 1e9 } else { 1e6 })
        .collect();
    let feats: Vec<f64> = mesh
        .vertices
        .iter()
        .flat_map(|p| [p[0], 0.1 * p[1]])
        .collect();
    let volumes: Vec<f64> = (0..nt).map(|t| mesh.signed_volume(t)).collect();
    let opts = KMeansOptions {
        count: 20,
        seed: 4,
        max_iters: 100,
    };
    let mixes = |c: &Clusters| {
        let (ptr, tets) = c.members();
        (0..c.count)
            .filter(|&k| {
                let s = &tets[ptr[k]..ptr[k + 1]];
                s.iter()
                    .any(|&t| stiffness[t as usize] != stiffness[s[0] as usize])
            })
            .count()
    };
    let blind = cluster_tets(&mesh, &volumes, &vec![1.0; nt], &feats, 2, &opts).unwrap();
    assert!(
        mixes(&blind) >= 1,
        "the test needs features blind to the stiff part"
    );
    let aware = cluster_tets(&mesh, &volumes, &stiffness, &feats, 2, &opts).unwrap();
    assert_eq!(mixes(&aware), 0);
    let (ptr, tets) = aware.members();
    let stiff_clusters = (0..aware.count)
        .filter(|&k| stiffness[tets[ptr[k]] as usize] > 1e8)
        .count();
    // 2 % of 20 clusters rounds down to none: the stiff band still gets one.
    assert_eq!(stiff_clusters, 1);
    assert_eq!(aware.count, 20);
    // Equal stiffness everywhere gives k-means on the features alone, as before.
    assert_eq!(
        cluster_tets(&mesh, &volumes, &vec![1e6; nt], &feats, 2, &opts).unwrap(),
        blind
    );
    // Two bands need two clusters; one is an error naming the key.
    let one = KMeansOptions { count: 1, ..opts };
    let e = cluster_tets(&mesh, &volumes, &stiffness, &feats, 2, &one).unwrap_err();
    assert!(e.to_string().contains("subspace.clusters"), "{e}");
    // A band larger by volume gets its share: stiff half and soft half, 10 clusters each.
    let halves: Vec<f64> = (0..nt)
        .map(|t| if centroid_x(t) < 0.5 { 1e9 } else { 1e6 })
        .collect();
    let split = cluster_tets(&mesh, &volumes, &halves, &feats, 2, &opts).unwrap();
    let (ptr, tets) = split.members();
    let stiff_half = (0..split.count)
        .filter(|&k| halves[tets[ptr[k]] as usize] > 1e8)
        .count();
    assert_eq!((stiff_half, split.count), (10, 20));
}

/// A random `rows × cols` matrix.
fn random_mat(rng: &mut Rng, rows: usize, cols: usize) -> faer::Mat<f64> {
    faer::Mat::<f64>::from_fn(rows, cols, |_, _| rng.sym())
}

#[test]
fn modal_coordinates_diagonalize_the_pencil_on_the_metric_range() {
    let mut rng = Rng(11);
    let k = 9;
    // A metric with two null directions (seven independent columns) and an SPD A.
    let b = random_mat(&mut rng, 7, k);
    let metric = b.transpose() * &b;
    let g = random_mat(&mut rng, k, k);
    let a = g.transpose() * &g + faer::Mat::<f64>::identity(k, k) * 0.5 + &metric * 30.0;
    let (t, sigma) = modal_coordinates(a.as_ref(), metric.as_ref(), 1e-8).unwrap();
    assert_eq!(t.ncols(), 7, "two null directions dropped");
    let tmt = t.transpose() * &metric * &t;
    let tat = t.transpose() * &a * &t;
    for i in 0..7 {
        for j in 0..7 {
            let id = f64::from(u8::from(i == j));
            assert!(
                (tmt[(i, j)] - id).abs() < 1e-10,
                "TᵀMT[{i},{j}] = {}",
                tmt[(i, j)]
            );
            assert!(
                (tat[(i, j)] - id * sigma[i]).abs() < 1e-9 * sigma[6],
                "TᵀAT not diagonal"
            );
        }
    }
    // T Σ⁻¹ Tᵀ is the inverse of A on the metric's range, computed independently.
    let (a_plus, dropped) = range_inverse(a.as_ref(), metric.as_ref(), 1e-8).unwrap();
    assert_eq!(dropped, 2);
    let inv_sigma =
        faer::Mat::<f64>::from_fn(7, 7, |i, j| if i == j { 1.0 / sigma[i] } else { 0.0 });
    let via_modes = &t * &inv_sigma * t.transpose();
    let err = (&via_modes - &a_plus).norm_max() / a_plus.norm_max();
    assert!(
        err < 1e-10,
        "T Σ⁻¹ Tᵀ differs from the range inverse by {err:e}"
    );
    // Bad input is refused, not returned as garbage.
    let mut nan = a.clone();
    nan[(0, 0)] = f64::NAN;
    assert!(modal_coordinates(nan.as_ref(), metric.as_ref(), 1e-8).is_none());
    let zero = faer::Mat::<f64>::zeros(k, k);
    assert!(modal_coordinates(a.as_ref(), zero.as_ref(), 1e-8).is_none());
    let negative = &a * -1.0;
    assert!(modal_coordinates(negative.as_ref(), metric.as_ref(), 1e-8).is_none());
}

#[test]
fn skinning_gradient_map_matches_the_dense_map_of_the_same_basis() {
    // The Kronecker-structured map and its fused kernels against the general dense map of the
    // very same basis, in the same (random, non-square) coordinates.
    let mesh = generate::box_mesh([1.0, 0.4, 0.3], [6, 3, 2]).unwrap();
    let (n, nt) = (mesh.num_vertices(), mesh.num_tets());
    let mut rng = Rng(5);
    let m = 3; // 4m = 12: the kernels' 8-lane body and remainder both run
    let w = random_mat(&mut rng, n, m);
    let skin = SkinningBasis::new(mesh.vertices.clone(), &w);
    let dense = DenseBasis {
        columns: skin.to_dense(),
    };
    let geom = ElementGeometry::new(&mesh).unwrap();
    let clusters = Clusters {
        of_tet: (0..nt).map(|t| (t % 72) as u32).collect(),
        count: 72,
    };
    let weights: Vec<f64> = (0..nt)
        .map(|t| geom.volume[t] * (1.0 + (t % 3) as f64))
        .collect();
    let avg = clusters.averaging_operator(&weights).unwrap();
    // T acts on the 4m axis (4m × 10); for the dense map it is T ⊗ I₃ with the skinning
    // coordinates' layouts: z[3a + r] = Σ_i T[a, i] x[r·10 + i].
    let (kh, kw) = (4 * m, 10);
    let t = random_mat(&mut rng, kh, kw);
    let t_dense = faer::Mat::<f64>::from_fn(3 * kh, 3 * kw, |row, col| {
        let (a, r) = (row / 3, row % 3);
        let (rc, i) = (col / kw, col % kw);
        if r == rc { t[(a, i)] } else { 0.0 }
    });
    let map_s = GradientMap::new(&mesh, &geom, &skin, &avg).in_coordinates(t.as_ref());
    let map_d = GradientMap::new(&mesh, &geom, &dense, &avg).in_coordinates(t_dense.as_ref());
    assert!(map_s.is_skinning() && !map_d.is_skinning());
    assert!(map_s.num_blocks() > 1, "several blocks are exercised");
    let x: Vec<f64> = (0..3 * kw).map(|_| rng.sym()).collect();
    let r = avg.num_clusters();
    let (mut gs, mut gd) = (vec![0.0; 9 * r], vec![0.0; 9 * r]);
    map_s.apply(&x, &mut gs);
    map_d.apply(&x, &mut gd);
    let scale = gd.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    assert!(scale > 0.0);
    for (a, b) in gs.iter().zip(&gd) {
        assert!((a - b).abs() <= 1e-12 * scale, "gradients {a} vs {b}");
    }
    // Transpose and fused local step (visit: a fixed nonlinear function of the gradient).
    for (b, &(lo, hi)) in map_s.ranges.clone().iter().enumerate() {
        let y: Vec<f64> = (0..9 * (hi - lo)).map(|_| rng.sym()).collect();
        let (mut ts, mut td) = (vec![0.0; 3 * kw], vec![0.0; 3 * kw]);
        map_s.transpose_block(b, &y, &mut ts);
        map_d.transpose_block(b, &y, &mut td);
        for (a, v) in ts.iter().zip(&td) {
            assert!(
                (a - v).abs() <= 1e-12 * (1.0 + v.abs()),
                "transpose {a} vs {v}"
            );
        }
        // Groups of 1 and of 4 rows (a cluster with its moments): the visit mixes a group's
        // rows, as the linear rotation fit does.
        for group in [1, 4] {
            let visit = |c: usize, g: &mut [f64]| {
                let total: f64 = g.iter().sum();
                g.iter_mut()
                    .enumerate()
                    .for_each(|(i, v)| *v = (*v + c as f64 + 0.1 * i as f64 * total).sin());
                Ok(())
            };
            let mut scratch = vec![0.0; 9 * (hi - lo)];
            let (mut ls, mut ld) = (vec![0.0; 3 * kw], vec![0.0; 3 * kw]);
            map_s
                .local_block(b, &x, &mut scratch, &mut ls, group, &mut { visit })
                .unwrap();
            map_d
                .local_block(b, &x, &mut scratch, &mut ld, group, &mut { visit })
                .unwrap();
            for (a, v) in ls.iter().zip(&ld) {
                assert!(
                    (a - v).abs() <= 1e-11 * (1.0 + v.abs()),
                    "local step (groups of {group}) {a} vs {v}"
                );
            }
        }
    }
}
