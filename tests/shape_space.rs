//! Shape-space eigenfunctions in the core: the families' cubature and meshes against analytic
//! volumes, the shipped box field against the analytic Neumann eigenvalues and the FEM
//! eigensolver at held-out β (both sides of an eigenvalue crossing), the fast evaluator against
//! f64, scenes that simulate in the field's subspace, and bad input.

mod common;

use romflex::fem::{Material, MaterialField};
use romflex::rng::SplitMix64;
use romflex::shape_space::{
    LoadedFamily, Range, ShapeFamily, Transfer, box_laplace_eigenvalues, compare, evaluate,
    fem_spectrum, field_modes, load_field,
};
use std::path::{Path, PathBuf};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data")
        .join(name)
}

fn loaded(family: ShapeFamily) -> LoadedFamily {
    LoadedFamily::load(family, Path::new(".")).unwrap()
}

fn cubature_volume(f: &LoadedFamily, beta: &[f64], n: usize) -> f64 {
    let mut rng = SplitMix64(7);
    let c = f.sample(beta, n, &mut rng).unwrap();
    assert_eq!(c.points.len(), n);
    c.weights.iter().sum()
}

#[test]
fn cubature_and_meshes_have_the_shapes_volumes() {
    let pi = std::f64::consts::PI;
    let torus = loaded(ShapeFamily::Torus {
        major: Range::Span([0.6, 0.9]),
        minor: Range::Span([0.15, 0.3]),
    });
    let holed = loaded(ShapeFamily::HoledBar {
        size: [2.0, 0.6, 0.4],
        hole_x: Range::Span([0.5, 1.5]),
        hole_radius: Range::Span([0.1, 0.2]),
    });
    let boxes = loaded(ShapeFamily::Box {
        size: [
            Range::Span([0.6, 1.6]),
            Range::Fixed(1.0),
            Range::Fixed(0.5),
        ],
    });
    let cases: [(&LoadedFamily, Vec<f64>, f64); 3] = [
        (&torus, vec![0.75, 0.2], 2.0 * pi * pi * 0.75 * 0.2 * 0.2),
        (
            &holed,
            vec![0.8, 0.15],
            2.0 * 0.6 * 0.4 - pi * 0.15 * 0.15 * 0.4,
        ),
        (&boxes, vec![1.3], 1.3 * 0.5),
    ];
    for (family, beta, exact) in cases {
        let mc = cubature_volume(family, &beta, 20_000);
        // Quasi-random points: the volume estimate is far better than 1/√n.
        assert!(
            (mc / exact - 1.0).abs() < 0.01,
            "{:?}: cubature volume {mc} vs {exact}",
            family.family
        );
        let mesh = family.mesh(&beta, 30).unwrap();
        let v = mesh.total_volume();
        assert!(
            (v / exact - 1.0).abs() < 0.03,
            "{:?}: mesh volume {v} vs {exact}",
            family.family
        );
        assert!((0..mesh.num_tets()).all(|t| mesh.signed_volume(t) > 0.0));
    }
}

#[test]
fn deformed_mesh_family_weights_follow_the_map() {
    let Some(mesh) = common::shared_data("meshes/octopus_1k.mesh") else {
        return;
    };
    let family = loaded(ShapeFamily::Deformed {
        mesh: mesh.clone(),
        axis: 0,
        stretch: Range::Span([0.8, 1.4]),
        bend: Range::Span([0.0, 0.5]),
    });
    let rest = family.rest.as_ref().unwrap();
    let (lo, hi) = rest.mesh.bounding_box();
    let scale = 1.0 / (0..3).map(|d| hi[d] - lo[d]).fold(0.0, f64::max);
    // The bend limit is checked against the mesh's own size (in its units); keep κ small.
    let beta = [1.2, 0.2 * scale];
    let member = family.mesh(&beta, 1).unwrap();
    let mc = cubature_volume(&family, &beta, 20_000);
    let v = member.total_volume();
    assert!(
        (mc / v - 1.0).abs() < 0.02,
        "weights {mc} vs mapped mesh volume {v}"
    );
}

#[test]
fn bad_families_and_parameters_are_refused() {
    let bad = ShapeFamily::Torus {
        major: Range::Span([0.2, 0.4]),
        minor: Range::Span([0.3, 0.5]),
    };
    let err = LoadedFamily::load(bad, Path::new(".")).unwrap_err();
    assert!(err.to_string().contains("major"), "{err}");
    let boxes = loaded(ShapeFamily::Box {
        size: [
            Range::Span([0.6, 1.6]),
            Range::Fixed(1.0),
            Range::Fixed(0.5),
        ],
    });
    let err = boxes.mesh(&[2.0], 10).unwrap_err();
    assert!(err.to_string().contains("outside"), "{err}");
    let err = boxes.mesh(&[1.0, 1.0], 10).unwrap_err();
    assert!(err.to_string().contains("parameters"), "{err}");
    let reversed = ShapeFamily::Box {
        size: [
            Range::Span([1.6, 0.6]),
            Range::Fixed(1.0),
            Range::Fixed(0.5),
        ],
    };
    assert!(LoadedFamily::load(reversed, Path::new(".")).is_err());
}

/// The shipped box field (data/shape_space/box_field.json, `romflex train
/// data/shape_space/box.toml`) and its family.
fn box_field() -> (romflex::shape_space::ShapeFieldWeights, LoadedFamily) {
    let path = data("shape_space/box_field.json");
    let field = load_field(&path).unwrap();
    let family = LoadedFamily::of_model(&field, &path).unwrap();
    (field, family)
}

/// The functions used (the field may have a few more, trained as guards).
const USED: usize = 16;

/// The material of the shape-space comparisons (E = 1e5, ν = 0.3, ρ = 1000), as in the bench.
fn soft_material(tets: usize) -> MaterialField {
    MaterialField::uniform(
        Material {
            youngs: 1e5,
            poisson: 0.3,
            density: 1000.0,
        },
        tets,
    )
}

/// The field's continuum Ritz values at box a × 1 × 0.5 and the analytic Neumann ones.
fn box_spectrum(a: f64) -> (Vec<f64>, Vec<f64>, faer::Mat<f64>) {
    let (field, family) = box_field();
    let mut rng = SplitMix64(99);
    let cubature = family.sample(&[a], 40_000, &mut rng).unwrap();
    let (ritz, t) =
        romflex::shape_space::spectrum::continuous_ritz(&field, &cubature, &[a]).unwrap();
    let exact = box_laplace_eigenvalues([a, 1.0, 0.5], USED);
    (ritz[..USED].to_vec(), exact, t)
}

#[test]
fn box_field_matches_the_analytic_neumann_eigenvalues() {
    // Training draws a continuously, so every member here is unseen.
    for a in [0.75, 1.15, 1.45] {
        let (ritz, exact, _) = box_spectrum(a);
        let err: Vec<f64> = (1..ritz.len()).map(|i| ritz[i] / exact[i] - 1.0).collect();
        let worst8 = err[..8].iter().fold(0.0f64, |m, e| m.max(e.abs()));
        let worst = err.iter().fold(0.0f64, |m, e| m.max(e.abs()));
        eprintln!("a = {a}: worst error modes 1-8 {worst8:.4}, all {worst:.4}");
        assert!(ritz[0].abs() < 1e-6 * exact[1], "the constant: {}", ritz[0]);
        assert!(
            worst8 < 0.02,
            "a = {a}: modes 1–8 off by {worst8} ({err:?})"
        );
        assert!(worst < 0.05, "a = {a}: modes 1–15 off by {worst} ({err:?})");
    }
}

#[test]
fn both_sides_of_the_crossing_find_both_modes() {
    // cos(πx/a) (eigenvalue π²/a²) and cos(πy) (π²) swap order at a = 1: each side must
    // still have both, in the right order, as Ritz functions 1 and 2.
    let (field, family) = box_field();
    for a in [0.8, 1.3] {
        let mut rng = SplitMix64(5);
        let cubature = family.sample(&[a], 20_000, &mut rng).unwrap();
        let (_, t) =
            romflex::shape_space::spectrum::continuous_ritz(&field, &cubature, &[a]).unwrap();
        let phi = evaluate(&field, &cubature.points, &[a]).unwrap();
        let ritz = &phi * &t;
        let pi = std::f64::consts::PI;
        let x_mode = |p: &[f64; 3]| (pi * p[0] / a).cos();
        let y_mode = |p: &[f64; 3]| (pi * p[1]).cos();
        type Mode<'a> = &'a dyn Fn(&[f64; 3]) -> f64;
        let (first, second): (Mode, Mode) = if a < 1.0 {
            (&y_mode, &x_mode)
        } else {
            (&x_mode, &y_mode)
        };
        for (col, f) in [(1, first), (2, second)] {
            let (mut dot, mut ff, mut vv) = (0.0, 0.0, 0.0);
            for (i, p) in cubature.points.iter().enumerate() {
                let w = cubature.weights[i];
                dot += w * ritz[(i, col)] * f(p);
                ff += w * f(p) * f(p);
                vv += w * ritz[(i, col)] * ritz[(i, col)];
            }
            let cosine = dot.abs() / (ff * vv).sqrt();
            eprintln!("a = {a}, Ritz function {col}: |cos| = {cosine:.5}");
            assert!(
                cosine > 0.9998,
                "a = {a}: Ritz function {col} is not the expected mode (|cos| = {cosine})"
            );
        }
    }
}

#[test]
fn box_field_against_the_fem_eigensolver() {
    let (field, family) = box_field();
    let a = 1.05;
    let mesh = family.mesh(&[a], 24).unwrap();
    let mats = soft_material(mesh.num_tets());
    let fem = fem_spectrum(&mesh, &mats, USED).unwrap();
    for transfer in [Transfer::Nodal, Transfer::Projection] {
        let fm = field_modes(&field, &mesh, &mats, &[a], transfer).unwrap();
        let c = compare(&fm, &fem, &[a]).unwrap();
        let worst8 = c.relative_error[1..9]
            .iter()
            .fold(0.0f64, |m, e| m.max(e.abs()));
        let angles: Vec<f64> = c
            .groups
            .iter()
            .filter(|g| g.first > 0 && g.last <= 8)
            .filter_map(|g| g.angle_deg)
            .collect();
        eprintln!("FEM comparison ({transfer:?}): worst error 1-8 {worst8:.4}, angles {angles:?}");
        assert!(worst8 < 0.02, "{transfer:?}: {:?}", c.relative_error);
        // Measured up to 5.4° (a = 1.05 lies near the crossing at a = 1, where modes mix).
        assert!(
            angles.iter().all(|&x| x < 15.0),
            "{transfer:?}: subspace angles (modes 1–8): {angles:?}"
        );
        // Ritz values bound the FEM eigenvalues from above (both on this mesh).
        for i in 1..c.fem.len() {
            assert!(
                c.field[i] >= c.fem[i] * (1.0 - 1e-9),
                "{transfer:?}: mode {i}"
            );
        }
    }
}

#[test]
fn the_fast_evaluator_matches_a_plain_f64_network() {
    let (field, _) = box_field();
    let beta = [1.1];
    let points: Vec<[f64; 3]> = (0..300)
        .map(|i| {
            let t = i as f64 / 300.0;
            [1.1 * t, (7.0 * t).fract(), 0.5 * (13.0 * t).fract()]
        })
        .collect();
    let fast = evaluate(&field, &points, &beta).unwrap();
    let beta_hat = field.normalize_beta(&beta);
    let mut worst: f64 = 0.0;
    let mut size: f64 = 0.0;
    for (p, &x) in points.iter().enumerate() {
        let h = field.evaluate_f64(x, &beta_hat);
        assert_eq!(fast[(p, 0)], 1.0);
        for j in 1..field.functions {
            worst = worst.max((fast[(p, j)] - h[j - 1]).abs());
            size = size.max(h[j - 1].abs());
        }
    }
    eprintln!("f32 evaluator vs f64: {worst:e} of {size}");
    assert!(worst < 2e-6 * size, "{worst} of {size}");
}

#[test]
fn bad_models_and_parameters_are_clear_errors() {
    let (field, _) = box_field();
    let mesh = romflex::mesh::generate::box_mesh([1.0, 1.0, 0.5], [4, 4, 2]).unwrap();
    let mats = soft_material(mesh.num_tets());
    let err = field_modes(&field, &mesh, &mats, &[2.5], Transfer::Nodal)
        .err()
        .unwrap();
    assert!(
        err.to_string().contains("outside the trained range"),
        "{err}"
    );
    let err = field_modes(&field, &mesh, &mats, &[1.0, 2.0], Transfer::Projection)
        .err()
        .unwrap();
    assert!(err.to_string().contains("beta has 2 values"), "{err}");
    let dir = std::env::temp_dir().join(format!("romflex-shape-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let corrupt = dir.join("corrupt.json");
    std::fs::write(&corrupt, "{\"functions\": 16, \"layers\": [").unwrap();
    let err = load_field(&corrupt).unwrap_err();
    assert!(err.to_string().contains("corrupt.json"), "{err}");
    let mut mismatched = field.clone();
    mismatched.functions = 12;
    let path = dir.join("mismatched.json");
    mismatched.save(&path).unwrap();
    let err = load_field(&path).unwrap_err();
    assert!(err.to_string().contains("functions need"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_scene_simulates_in_the_field_subspace_about_as_well_as_in_fem_eigenmodes() {
    // The shipped hanging box, shortened: the field's 16 functions (carried onto the mesh by
    // nodal values and by the elliptic projection) against the FEM skinning eigenmodes of the
    // same mesh (all free-body modes held at the pins by constraints), each against the
    // full-space reference, computed once and reused.
    let dir = std::env::temp_dir().join(format!("romflex-shape-scene-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let reference = dir.join("reference.bin");
    let mut scene = romflex::scene::Scene::load(&data("shape_space_box.toml")).unwrap();
    scene.spec.solve.steps = 40;
    let skinning = romflex::scene::SubspaceKind::Skinning;
    let shape = romflex::scene::SubspaceKind::ShapeSpace;
    // Several kinds take a dimension (192 = 16 skinning modes), one kind its mode count.
    let run = |scene: &romflex::scene::Scene, kinds: &[romflex::scene::SubspaceKind]| {
        let modes = if kinds.len() > 1 { 192 } else { 16 };
        romflex::bench::sweep(
            scene,
            kinds,
            &[modes],
            &[100],
            &romflex::bench::SweepOptions {
                reference: Some(&reference),
                budget: false,
                crom_model: None,
                ..Default::default()
            },
            |_| {},
        )
        .unwrap()
    };
    let nodal_report = run(&scene, &[skinning, shape]);
    scene.spec.subspace.as_mut().unwrap().transfer = Some(Transfer::Projection);
    let projected_report = run(&scene, &[shape]);
    let err = |report: &romflex::bench::SweepReport, k| {
        report
            .runs
            .iter()
            .find(|r| r.kind == k)
            .map(|r| (r.trajectory_rel_error, r.unconverged_steps, r.dim))
            .unwrap()
    };
    let (fem, fem_unconverged, fem_dim) = err(&nodal_report, skinning);
    for (name, report) in [("nodal", &nodal_report), ("projection", &projected_report)] {
        let (field, field_unconverged, field_dim) = err(report, shape);
        eprintln!(
            "trajectory error: FEM modes {fem:.4} (dim {fem_dim}), field ({name}) {field:.4} \
             (dim {field_dim})"
        );
        assert_eq!(fem_dim, field_dim, "equal subspace sizes");
        assert_eq!((fem_unconverged, field_unconverged), (0, 0));
        assert!(
            field < 0.5,
            "the field's run ({name}) is far from the reference: {field}"
        );
        assert!(
            field <= 1.5 * fem,
            "field error ({name}) {field} vs FEM eigenmodes {fem}: more than 1.5×"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The knight family (a TetGen mesh with slivers, stretched and bent): its vertex values carry
/// the field onto the mesh with inflated gradients on the slivers; the elliptic projection
/// keeps the field's own accuracy. The member is held out (training draws β continuously) and
/// the bench's worst; FEM eigenvalues of the same mesh are the truth.
#[test]
fn the_projection_carries_the_knight_field_onto_its_sliver_mesh() {
    if common::shared_data("meshes/knight_10k.mesh").is_none() {
        return;
    }
    let path = data("shape_space/knight_field.json");
    let field = load_field(&path).unwrap();
    let family = LoadedFamily::of_model(&field, &path).unwrap();
    let beta = [0.89, 0.2];
    let mesh = family.mesh(&beta, 48).unwrap();
    let mats = soft_material(mesh.num_tets());
    let fem = fem_spectrum(&mesh, &mats, USED).unwrap();
    let [nodal, projected] = [Transfer::Nodal, Transfer::Projection].map(|t| {
        let c = compare(
            &field_modes(&field, &mesh, &mats, &beta, t).unwrap(),
            &fem,
            &beta,
        )
        .unwrap();
        for i in 1..USED {
            assert!(
                c.field[i] >= c.fem[i] * (1.0 - 1e-9),
                "{t:?}: mode {i} below FEM"
            );
        }
        let worst = c.relative_error[1..]
            .iter()
            .fold(0.0f64, |m, e| m.max(e.abs()));
        let angle = c
            .groups
            .iter()
            .filter(|g| g.first > 0 && g.last <= 8)
            .filter_map(|g| g.angle_deg)
            .fold(0.0f64, f64::max);
        (worst, angle)
    });
    eprintln!("knight {beta:?}: nodal worst {nodal:?}, projection {projected:?}");
    // Measured (the 4 × 96 field, 16000 steps): nodal 10.80 % (3.9°), projection 1.46 %
    // (1.6°). The target, ≤ 2 % over modes 1–8 (≤ 5 % to 15), is the bound.
    assert!(
        projected.0 <= 0.02,
        "projection: worst error {}",
        projected.0
    );
    assert!(
        projected.0 < 0.3 * nodal.0,
        "projection {} vs nodal {}: no gain",
        projected.0,
        nodal.0
    );
    assert!(projected.1 < 3.0, "projection: angle {}°", projected.1);
}
