//! Sparse Cholesky with nested dissection orderings (large meshes) against AMD (small-problem
//! default), on the two operators the eigensolver and the full-space simulator factor: the
//! vertex-level H_w + M and the DOF-level K + M of a cube above the nested-dissection threshold.

use faer::Mat;
use romflex::fem::stiffness_matrix;
use romflex::fem::{ElementGeometry, Material, MaterialField, mass, stiffness_block_traces};
use romflex::linalg::ordering::NESTED_DISSECTION_MIN;
use romflex::linalg::{DofMap, Pattern, SparseCholesky};
use romflex::mesh::generate;
use std::sync::Arc;

fn residual(a: faer::sparse::SparseColMatRef<'_, usize, f64>, x: &Mat<f64>, b: &Mat<f64>) -> f64 {
    let r = a * x - b;
    r.norm_l2() / b.norm_l2()
}

#[test]
fn nested_dissection_factors_solve_like_amd_with_less_fill() {
    let mesh = generate::box_mesh([1.0, 1.0, 1.0], [29, 29, 29]).unwrap();
    let n = mesh.num_vertices();
    assert!(
        n >= NESTED_DISSECTION_MIN,
        "{n} vertices: below the threshold"
    );
    let mats = MaterialField::uniform(
        Material {
            youngs: 1e5,
            poisson: 0.45,
            density: 1000.0,
        },
        mesh.num_tets(),
    );
    let geom = Arc::new(ElementGeometry::new(&mesh).unwrap());
    let pattern = Pattern::new(&mesh.tets, DofMap::all_free(n));
    let masses = mass::lumped_vertex_masses(&mesh, &geom, &mats.density());

    // Vertex level: H_w + M.
    let mut hw = stiffness_block_traces(&mesh, geom.clone(), mats.lame(), &pattern);
    {
        let (sym, vals) = hw.parts_mut();
        let (cp, ri) = (sym.col_ptr(), sym.row_idx());
        for c in 0..n {
            for k in cp[c]..cp[c + 1] {
                if ri[k] == c {
                    vals[k] += 1e3 * masses[c];
                }
            }
        }
    }
    let b = Mat::<f64>::from_fn(n, 5, |i, j| ((i * 7 + 3 * j) % 13) as f64 - 6.0);
    let fill = pattern
        .fill_ordering(1)
        .unwrap()
        .expect("nested dissection above threshold");
    let mut nd = SparseCholesky::analyse_ordered(hw.as_ref(), Some(&fill)).unwrap();
    nd.factor(hw.as_ref()).unwrap();
    let mut amd = SparseCholesky::analyse_ordered(hw.as_ref(), None).unwrap();
    amd.factor(hw.as_ref()).unwrap();
    // The automatic choice from the matrix graph is nested dissection too.
    let mut auto = SparseCholesky::analyse(hw.as_ref()).unwrap();
    auto.factor(hw.as_ref()).unwrap();
    assert!(
        (nd.factor_len() as f64) < 0.8 * amd.factor_len() as f64,
        "nested dissection {} vs AMD {} factor values",
        nd.factor_len(),
        amd.factor_len()
    );
    assert!((auto.factor_len() as f64) < 0.8 * amd.factor_len() as f64);
    let mut x_nd = b.clone();
    nd.solve_columns_in_place(x_nd.as_mut()).unwrap();
    let mut x_amd = b.clone();
    amd.solve_columns_in_place(x_amd.as_mut()).unwrap();
    assert!(residual(hw.as_ref(), &x_nd, &b) < 1e-12);
    assert!(residual(hw.as_ref(), &x_amd, &b) < 1e-12);
    let diff = (&x_nd - &x_amd).norm_l2() / x_amd.norm_l2();
    assert!(diff < 1e-10, "orderings disagree by {diff:e}");
    // Column chunks on separate threads = one column at a time.
    for j in 0..b.ncols() {
        let mut col: Vec<f64> = b.col(j).iter().copied().collect();
        nd.solve_in_place(&mut col).unwrap();
        let e = col
            .iter()
            .zip(x_nd.col(j).iter())
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
        assert!(e <= 1e-12 * x_nd.norm_max(), "column {j} differs by {e:e}");
    }

    // DOF level: K + M with the vertex ordering expanded to 3 unknowns per vertex.
    let mut k = stiffness_matrix(&mesh, geom.clone(), mats.lame(), &pattern);
    let m3: Vec<f64> = masses.iter().flat_map(|&m| [1e3 * m; 3]).collect();
    k.add_diagonal(&m3);
    let fill3 = pattern.fill_ordering(3).unwrap().expect("above threshold");
    assert_eq!(fill3.len(), 3 * n);
    let mut nd3 = SparseCholesky::analyse_ordered(k.as_faer(), Some(&fill3)).unwrap();
    nd3.factor(k.as_faer()).unwrap();
    let b3 = Mat::<f64>::from_fn(3 * n, 2, |i, j| ((i * 5 + j) % 11) as f64 - 5.0);
    let mut x3 = b3.clone();
    nd3.solve_columns_in_place(x3.as_mut()).unwrap();
    assert!(residual(k.as_faer(), &x3, &b3) < 1e-12);
    // A mismatched ordering is refused, not used.
    let err = SparseCholesky::analyse_ordered(k.as_faer(), Some(&fill)).err();
    assert!(
        err.is_some_and(|e| e.to_string().contains("does not match")),
        "a vertex ordering was accepted for the 3n matrix"
    );
}

#[test]
fn small_problems_keep_amd() {
    let mesh = generate::box_mesh([1.0, 1.0, 1.0], [4, 4, 4]).unwrap();
    let pattern = Pattern::new(&mesh.tets, DofMap::all_free(mesh.num_vertices()));
    assert!(pattern.fill_ordering(3).unwrap().is_none());
}
