//! Mesh-level FEM operators against independent truths: rigid null space, uniform-strain
//! energy, the cotangent Laplacian identity, mass totals, gradient/Hessian finite differences,
//! and thread-count independence of assembly.

mod common;
use common::Rng;
use romflex::fem::{
    ElasticModel, ElementGeometry, EnergyModel, Material, mass, stiffness_block_traces,
    stiffness_matrix,
};
use romflex::linalg::{DofMap, Pattern};
use romflex::mesh::{TetMesh, generate};
use std::sync::Arc;

const STEEL_ISH: Material = Material {
    youngs: 2.0e5,
    poisson: 0.3,
    density: 1000.0,
};

/// A box with every vertex jittered so no symmetry hides an error.
fn jittered_box(cells: [usize; 3]) -> TetMesh {
    let mut m = generate::box_mesh([1.0, 0.6, 0.4], cells).unwrap();
    let mut rng = Rng(11);
    let h = 0.15 / cells[0] as f64;
    m.map_vertices(|p| {
        [
            p[0] + h * rng.sym(),
            p[1] + h * rng.sym(),
            p[2] + h * rng.sym(),
        ]
    });
    assert!((0..m.num_tets()).all(|t| m.signed_volume(t) > 0.0));
    m
}

struct Setup {
    mesh: TetMesh,
    geom: Arc<ElementGeometry>,
    pattern: Arc<Pattern>,
}

fn setup(cells: [usize; 3]) -> Setup {
    let mesh = jittered_box(cells);
    let geom = Arc::new(ElementGeometry::new(&mesh).unwrap());
    let pattern = Pattern::new(&mesh.tets, DofMap::all_free(mesh.num_vertices()));
    Setup {
        mesh,
        geom,
        pattern,
    }
}

fn lame(s: &Setup) -> Vec<romflex::fem::Lame> {
    vec![STEEL_ISH.lame(); s.mesh.num_tets()]
}

#[test]
fn rigid_motions_are_in_the_kernel_of_k() {
    let s = setup([4, 3, 2]);
    let k = stiffness_matrix(&s.mesh, s.geom.clone(), lame(&s), &s.pattern);
    let scale = k.values.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    let n = s.mesh.num_vertices();
    for mode in 0..6 {
        let u: Vec<f64> = (0..n)
            .flat_map(|v| {
                let p = s.mesh.vertices[v];
                match mode {
                    0..=2 => {
                        let mut t = [0.0; 3];
                        t[mode] = 1.0;
                        t
                    }
                    3 => [0.0, -p[2], p[1]],
                    4 => [p[2], 0.0, -p[0]],
                    _ => [-p[1], p[0], 0.0],
                }
            })
            .collect();
        let ku = k.mul_vec(&u);
        let norm = ku.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        assert!(
            norm <= 1e-11 * scale,
            "mode {mode}: |K u|∞ = {norm:e} (scale {scale:e})"
        );
    }
}

#[test]
fn uniform_strain_energy_is_exact() {
    let s = setup([3, 3, 3]);
    let k = stiffness_matrix(&s.mesh, s.geom.clone(), lame(&s), &s.pattern);
    let eps = nalgebra::Matrix3::new(
        0.01, 0.002, -0.003, 0.002, -0.004, 0.005, -0.003, 0.005, 0.007,
    );
    let u: Vec<f64> = s
        .mesh
        .vertices
        .iter()
        .flat_map(|p| (eps * nalgebra::Vector3::from(*p)).data.0[0])
        .collect();
    let utku: f64 = u.iter().zip(k.mul_vec(&u)).map(|(a, b)| a * b).sum();
    let l = STEEL_ISH.lame();
    let w = l.mu * eps.norm_squared() + 0.5 * l.lambda * eps.trace().powi(2);
    let vol = s.mesh.total_volume();
    assert!(
        (utku - 2.0 * vol * w).abs() <= 1e-10 * utku.abs(),
        "uᵀKu = {utku}, 2·vol·W = {}",
        2.0 * vol * w
    );
}

/// Independent cotangent Laplacian: for edge (i, j) of a tet with opposite edge (k, l),
/// L_ij −= |e_kl| cot θ_kl / 6, θ_kl the dihedral angle at edge kl.
fn cotangent_laplacian(mesh: &TetMesh) -> Vec<std::collections::HashMap<usize, f64>> {
    let n = mesh.num_vertices();
    let mut l = vec![std::collections::HashMap::new(); n];
    let v = |i: u32| nalgebra::Vector3::from(mesh.vertices[i as usize]);
    for tet in &mesh.tets {
        for a in 0..4 {
            for b in a + 1..4 {
                let others: Vec<usize> = (0..4).filter(|&c| c != a && c != b).collect();
                let (k, m) = (tet[others[0]], tet[others[1]]);
                let (i, j) = (tet[a], tet[b]);
                // Dihedral angle at edge (k, m) between faces (k, m, i) and (k, m, j).
                let e = (v(m) - v(k)).normalize();
                let pi = v(i) - v(k);
                let pj = v(j) - v(k);
                let di = pi - e * e.dot(&pi);
                let dj = pj - e * e.dot(&pj);
                let cos = di.dot(&dj) / (di.norm() * dj.norm());
                let sin = di.cross(&dj).norm() / (di.norm() * dj.norm());
                let w = (v(m) - v(k)).norm() * (cos / sin) / 6.0;
                *l[i as usize].entry(j as usize).or_insert(0.0) -= w;
                *l[j as usize].entry(i as usize).or_insert(0.0) -= w;
                *l[i as usize].entry(i as usize).or_insert(0.0) += w;
                *l[j as usize].entry(j as usize).or_insert(0.0) += w;
            }
        }
    }
    l
}

#[test]
fn diagonal_blocks_of_k_sum_to_scaled_cotangent_laplacian() {
    let s = setup([3, 2, 2]);
    let k = stiffness_matrix(&s.mesh, s.geom.clone(), lame(&s), &s.pattern).to_dense();
    let lap = cotangent_laplacian(&s.mesh);
    let l = STEEL_ISH.lame();
    let c = l.lambda + 4.0 * l.mu;
    let n = s.mesh.num_vertices();
    let mut max_err = 0.0f64;
    let mut max_val = 0.0f64;
    for i in 0..n {
        for j in 0..n {
            let hw = (0..3).map(|d| k[(3 * i + d, 3 * j + d)]).sum::<f64>();
            let want = c * lap[i].get(&j).copied().unwrap_or(0.0);
            max_err = max_err.max((hw - want).abs());
            max_val = max_val.max(want.abs());
        }
    }
    assert!(
        max_err <= 1e-10 * max_val,
        "max error {max_err:e} vs entries up to {max_val:e}"
    );
}

/// The vertex-level H_w assembled from element traces (without forming K) is the same
/// operator: (λ + 4μ) times the cotangent Laplacian, and equal to K's block traces.
#[test]
fn trace_assembly_equals_blocks_of_k_and_scaled_cotangent_laplacian() {
    let s = setup([3, 2, 2]);
    let hw = stiffness_block_traces(&s.mesh, s.geom.clone(), lame(&s), &s.pattern).to_dense();
    let traces = stiffness_matrix(&s.mesh, s.geom.clone(), lame(&s), &s.pattern)
        .block_traces()
        .to_dense();
    let lap = cotangent_laplacian(&s.mesh);
    let l = STEEL_ISH.lame();
    let c = l.lambda + 4.0 * l.mu;
    let n = s.mesh.num_vertices();
    let (mut err_lap, mut err_traces, mut max_val) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..n {
        for j in 0..n {
            let want = c * lap[i].get(&j).copied().unwrap_or(0.0);
            err_lap = err_lap.max((hw[(i, j)] - want).abs());
            err_traces = err_traces.max((hw[(i, j)] - traces[(i, j)]).abs());
            max_val = max_val.max(want.abs());
        }
    }
    assert!(err_lap <= 1e-10 * max_val, "vs Laplacian {err_lap:e}");
    assert!(
        err_traces <= 1e-12 * max_val,
        "vs block traces {err_traces:e}"
    );
}

#[test]
fn masses_sum_to_total_mass() {
    let s = setup([3, 2, 2]);
    let rho = vec![STEEL_ISH.density; s.mesh.num_tets()];
    let total = STEEL_ISH.density * s.mesh.total_volume();
    let lumped: f64 = mass::lumped_vertex_masses(&s.mesh, &s.geom, &rho)
        .iter()
        .sum();
    assert!((lumped - total).abs() <= 1e-12 * total);
    let m = mass::consistent_mass(&s.pattern, &s.geom, &rho);
    let ones_x: Vec<f64> = (0..s.mesh.num_vertices())
        .flat_map(|_| [1.0, 0.0, 0.0])
        .collect();
    let mx: f64 = m
        .mul_vec(&ones_x)
        .iter()
        .zip(&ones_x)
        .map(|(a, b)| a * b)
        .sum();
    assert!((mx - total).abs() <= 1e-12 * total);
    // Consistent mass is SPD: its smallest eigenvalue is positive.
    let e = m
        .to_dense()
        .self_adjoint_eigenvalues(faer::Side::Lower)
        .unwrap();
    assert!(e[0] > 0.0);
}

fn deformed(mesh: &TetMesh, seed: u64, amp: f64) -> Vec<f64> {
    let mut rng = Rng(seed);
    let r = common::rotation([1.0, 1.0, 0.0], 0.8);
    mesh.vertices
        .iter()
        .flat_map(|p| {
            let q = r * nalgebra::Vector3::from(*p);
            [
                q[0] + amp * rng.sym(),
                q[1] + amp * rng.sym(),
                q[2] + amp * rng.sym(),
            ]
        })
        .collect()
}

#[test]
fn mesh_gradient_and_hessian_match_finite_differences() {
    let s = setup([2, 2, 1]);
    for energy in [
        EnergyModel::Linear,
        EnergyModel::Arap,
        EnergyModel::Corotational,
        EnergyModel::StableNeoHookean,
    ] {
        let model = ElasticModel::new(&s.mesh, s.geom.clone(), energy, lame(&s));
        let x = deformed(&s.mesh, 5, 0.05);
        let (e0, grads) = model.element_gradients(&x).unwrap();
        assert!((e0 - model.energy(&x).unwrap()).abs() <= 1e-12 * e0.abs());
        let g = s.pattern.assemble_vector(&grads);
        let hess = s
            .pattern
            .gather_matrix(&model.element_hessians(&x, false).unwrap());
        let h = 1e-6;
        let mut rng = Rng(9);
        let dir: Vec<f64> = x.iter().map(|_| rng.sym()).collect();
        let shift = |s: f64| {
            x.iter()
                .zip(&dir)
                .map(|(a, d)| a + s * d)
                .collect::<Vec<_>>()
        };
        let fd = (model.energy(&shift(h)).unwrap() - model.energy(&shift(-h)).unwrap()) / (2.0 * h);
        let an: f64 = g.iter().zip(&dir).map(|(a, b)| a * b).sum();
        assert!(
            (fd - an).abs() <= 1e-6 * an.abs().max(1.0),
            "{energy:?}: directional derivative {an} vs FD {fd}"
        );
        let gp = s
            .pattern
            .assemble_vector(&model.element_gradients(&shift(h)).unwrap().1);
        let gm = s
            .pattern
            .assemble_vector(&model.element_gradients(&shift(-h)).unwrap().1);
        let hd = hess.mul_vec(&dir);
        let scale = hd.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        for i in 0..g.len() {
            let fd = (gp[i] - gm[i]) / (2.0 * h);
            assert!(
                (fd - hd[i]).abs() <= 1e-5 * scale,
                "{energy:?}: (H d)[{i}] = {} vs FD {fd}",
                hd[i]
            );
        }
    }
}

#[test]
fn assembly_is_identical_for_one_and_two_threads() {
    let s = setup([6, 5, 4]);
    let x = deformed(&s.mesh, 2, 0.05);
    let model = ElasticModel::new(
        &s.mesh,
        s.geom.clone(),
        EnergyModel::StableNeoHookean,
        lame(&s),
    );
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let (e, grads) = model.element_gradients(&x).unwrap();
            let h = s
                .pattern
                .gather_matrix(&model.element_hessians(&x, true).unwrap());
            (
                e,
                s.pattern.assemble_vector(&grads),
                h.values,
                model.energy(&x).unwrap(),
            )
        })
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a.0.to_bits(), b.0.to_bits());
    assert_eq!(a.3.to_bits(), b.3.to_bits());
    assert!(
        a.1.iter()
            .zip(&b.1)
            .all(|(p, q)| p.to_bits() == q.to_bits())
    );
    assert!(
        a.2.iter()
            .zip(&b.2)
            .all(|(p, q)| p.to_bits() == q.to_bits())
    );
}

#[test]
fn vertex_gradients_of_an_affine_field_are_exact() {
    let mesh = jittered_box([3, 2, 2]);
    let geom = romflex::fem::ElementGeometry::new(&mesh).unwrap();
    let a = [[0.3, -1.2, 0.5], [2.0, 0.1, -0.7], [-0.4, 0.9, 1.5]];
    let u: Vec<f64> = mesh
        .vertices
        .iter()
        .flat_map(|x| {
            std::array::from_fn::<f64, 3, _>(|c| 0.2 + (0..3).map(|d| a[c][d] * x[d]).sum::<f64>())
        })
        .collect();
    let g = geom.vertex_gradients(&mesh, &u);
    let worst = (0..mesh.num_vertices())
        .flat_map(|v| (0..9).map(move |k| (v, k)))
        .map(|(v, k)| (g[9 * v + k] - a[k / 3][k % 3]).abs())
        .fold(0.0f64, f64::max);
    assert!(worst < 1e-12, "{worst:e}");
}
