//! Neural subspaces without training: a field's basis on a mesh, model and snapshot files, the
//! barycentric transfer that POD needs to reach another mesh, carving, and bad input.

mod common;
use common::{Rng, load};
use faer::Mat;
use romflex::neural::{BarycentricMap, FieldWeights, Sequence, SnapshotSet, neural_basis};
use romflex::subspace::Subspace;
use romflex_training::{Activation, DenseLayer};

fn tmp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("romflex-neural-{}-{name}", std::process::id()))
}

/// A random ELU field 3 → 16 → 16 → 3k.
fn random_field(k: usize, seed: u64) -> FieldWeights {
    let mut rng = Rng(seed);
    let sizes = [3, 16, 16, 3 * k];
    let layers = sizes
        .windows(2)
        .map(|io| DenseLayer {
            inputs: io[0],
            outputs: io[1],
            weight: (0..io[0] * io[1])
                .map(|_| (rng.sym() / (io[0] as f64).sqrt()) as f32)
                .collect(),
            bias: (0..io[1]).map(|_| (0.3 * rng.sym()) as f32).collect(),
        })
        .collect();
    FieldWeights {
        k,
        activation: Activation::Elu,
        center: [0.5, 0.1, 0.1],
        scale: 2.0,
        layers,
    }
}

/// A linear "field" with one layer: g(X) = x̂ W + b, so the basis is known in closed form.
fn affine_field() -> FieldWeights {
    // k = 3: g_i = e_i (translations) from the bias alone.
    let mut bias = vec![0f32; 9];
    for i in 0..3 {
        bias[i * 3 + i] = 1.0;
    }
    FieldWeights {
        k: 3,
        activation: Activation::Elu,
        center: [0.0; 3],
        scale: 1.0,
        layers: vec![DenseLayer {
            inputs: 3,
            outputs: 9,
            weight: vec![0.0; 27],
            bias,
        }],
    }
}

const BAR: &str = r#"
[mesh]
box = { size = [1.0, 0.2, 0.2], cells = [10, 2, 2] }
[material]
model = "arap"
youngs = 1e5
poisson = 0.3
density = 1000.0
[solve]
kind = "dynamic"
dt = 0.01
steps = 10
"#;

fn dof_mass(prep: &romflex::body::Body) -> Vec<f64> {
    let geom = romflex::fem::ElementGeometry::new(&prep.mesh).unwrap();
    romflex::fem::mass::lumped_vertex_masses(&prep.mesh, &geom, &prep.materials.density())
        .iter()
        .flat_map(|&m| [m; 3])
        .collect()
}

#[test]
fn field_basis_is_m_orthonormal_spans_the_field_and_respects_pins() {
    let (_, prep) = load(BAR);
    let mass = dof_mass(&prep);
    let pts = &prep.mesh.vertices;
    // Translations: the basis spans exactly the three rigid translations.
    let b = neural_basis(&affine_field(), pts, &mass, None).unwrap();
    let dense = b.to_dense();
    for d in 0..3 {
        let t: Vec<f64> = (0..3 * pts.len())
            .map(|r| (r % 3 == d) as u8 as f64)
            .collect();
        let coeff = b.apply_transpose(&t.iter().zip(&mass).map(|(a, m)| a * m).collect::<Vec<_>>());
        let back = b.apply(&coeff);
        let err = back
            .iter()
            .zip(&t)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-12, "translation {d} not in the span: {err:e}");
    }
    // M-orthonormal columns (random field).
    let f = random_field(6, 9);
    let b = neural_basis(&f, pts, &mass, None).unwrap();
    let g = b.to_dense();
    for i in 0..6 {
        for j in 0..6 {
            let v: f64 = (0..g.nrows())
                .map(|r| g[(r, i)] * mass[r] * g[(r, j)])
                .sum();
            let want = if i == j { 1.0 } else { 0.0 };
            assert!((v - want).abs() < 1e-10, "BᵀMB[{i},{j}] = {v}");
        }
    }
    // The raw field columns lie in the span.
    let raw = romflex::neural::field_matrix(&f, pts);
    let mut worst = 0.0f64;
    for j in 0..6 {
        let col: Vec<f64> = (0..raw.nrows()).map(|r| raw[(r, j)]).collect();
        let mc: Vec<f64> = col.iter().zip(&mass).map(|(a, m)| a * m).collect();
        let back = b.apply(&b.apply_transpose(&mc));
        let nrm = col.iter().map(|v| v * v).sum::<f64>().sqrt();
        worst = worst.max(
            back.iter()
                .zip(&col)
                .map(|(a, c)| (a - c).powi(2))
                .sum::<f64>()
                .sqrt()
                / nrm,
        );
    }
    assert!(worst < 1e-10, "field columns leave the span by {worst:e}");
    // Pins: zero rows at pinned vertices.
    let pinned: Vec<bool> = pts.iter().map(|x| x[0] <= 0.0).collect();
    let b = neural_basis(&f, pts, &mass, Some(&pinned)).unwrap();
    let g = b.to_dense();
    for (v, _) in pinned.iter().enumerate().filter(|(_, p)| **p) {
        for d in 0..3 {
            assert!((0..6).all(|j| g[(3 * v + d, j)] == 0.0));
        }
    }
    // Dependent functions (all columns the same) are refused.
    let mut dup = affine_field();
    dup.layers[0].bias = vec![1.0; 9];
    let err = neural_basis(&dup, pts, &mass, None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("dependent"), "{err}");
    let _ = dense;
}

#[test]
fn model_save_load_evaluate_gives_identical_bases() {
    let (_, prep) = load(BAR);
    let mass = dof_mass(&prep);
    let f = random_field(5, 4);
    let path = tmp("model.json");
    f.save(&path).unwrap();
    let g = FieldWeights::load(&path).unwrap();
    assert_eq!(f, g, "parameters round-trip bit for bit");
    let a = neural_basis(&f, &prep.mesh.vertices, &mass, None)
        .unwrap()
        .to_dense();
    let b = neural_basis(&g, &prep.mesh.vertices, &mass, None)
        .unwrap()
        .to_dense();
    assert_eq!(a, b);
    // The f64 evaluator against a hand computation for one point.
    let x = [0.3, -0.1, 0.7];
    let mut h: Vec<f64> = (0..3).map(|d| (x[d] - f.center[d]) * f.scale).collect();
    for (l, layer) in f.layers.iter().enumerate() {
        let mut z: Vec<f64> = (0..layer.outputs)
            .map(|o| {
                layer.bias[o] as f64
                    + (0..layer.inputs)
                        .map(|i| h[i] * layer.weight[i * layer.outputs + o] as f64)
                        .sum::<f64>()
            })
            .collect();
        if l + 1 < f.layers.len() {
            z.iter_mut()
                .for_each(|v| *v = if *v > 0.0 { *v } else { v.exp() - 1.0 });
        }
        h = z;
    }
    let e = f.evaluate(&[x]);
    for (a, b) in e.iter().zip(&h) {
        assert!((a - b).abs() < 1e-14);
    }
    let _ = std::fs::remove_file(&path);
}

#[test]
fn bad_models_are_refused_with_the_reason() {
    let path = tmp("bad-model.json");
    let mut f = random_field(4, 1);
    f.layers[1].inputs = 15;
    std::fs::write(&path, serde_json::to_string(&f).unwrap()).unwrap();
    let e = FieldWeights::load(&path).unwrap_err().to_string();
    assert!(e.contains("layer 1") && e.contains("bad-model.json"), "{e}");
    let mut f = random_field(4, 1);
    f.layers[0].weight[3] = f32::NAN;
    let e = f.validate().unwrap_err().to_string();
    assert!(e.contains("non-finite"), "{e}");
    let mut f = random_field(4, 1);
    f.k = 5;
    assert!(f.validate().unwrap_err().to_string().contains("k = 5"));
    std::fs::write(&path, "{\"k\": 3,\n \"layers\": [}").unwrap();
    let e = FieldWeights::load(&path).unwrap_err().to_string();
    assert!(e.contains("line 2"), "{e}");
    let _ = std::fs::remove_file(&path);
    // A neural scene without a model, or a model for another kind.
    let text = format!("{BAR}\n[subspace]\nkind = \"neural\"\n");
    let text = text.replace("steps = 10", "steps = 10\nintegrator = \"reduced\"");
    let e = romflex::scene::Scene::from_str(&text, std::path::Path::new("s.toml")).unwrap_err();
    assert!(e.to_string().contains("subspace.model"), "{e}");
}

fn sample_set(seed: u64) -> SnapshotSet {
    let mut rng = Rng(seed);
    let points: Vec<[f64; 3]> = (0..7).map(|_| [rng.sym(), rng.sym(), rng.sym()]).collect();
    let sequences = (0..2)
        .map(|s| Sequence {
            name: format!("seq{s}"),
            points: points.clone(),
            times: (0..3).map(|f| 0.01 * (f + 1) as f64).collect(),
            frames: (0..3)
                .map(|_| (0..21).map(|_| rng.sym() * 1e-3).collect())
                .collect(),
        })
        .collect();
    SnapshotSet { sequences }
}

#[test]
fn native_snapshots_round_trip_bit_exactly_and_reject_damage() {
    let set = sample_set(5);
    let path = tmp("snap.rfsnap");
    set.save(&path).unwrap();
    assert_eq!(SnapshotSet::load(&path).unwrap(), set);
    // Truncated: the error names the byte offset.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
    let e = SnapshotSet::load(&path).unwrap_err().to_string();
    assert!(e.contains("snap.rfsnap") && e.contains("byte"), "{e}");
    // Trailing garbage.
    let mut more = bytes.clone();
    more.extend_from_slice(b"xx");
    std::fs::write(&path, &more).unwrap();
    assert!(
        SnapshotSet::load(&path)
            .unwrap_err()
            .to_string()
            .contains("after the last frame")
    );
    // Not a snapshot file.
    std::fs::write(&path, "hello\n").unwrap();
    assert!(
        SnapshotSet::load(&path)
            .unwrap_err()
            .to_string()
            .contains("line 1")
    );
    // Mismatched shapes, empty sequences, NaN.
    let mut bad = sample_set(5);
    bad.sequences[1].frames[2].pop();
    assert!(bad.save(&path).unwrap_err().to_string().contains("frame 2"));
    let mut bad = sample_set(5);
    bad.sequences[0].frames.clear();
    bad.sequences[0].times.clear();
    assert!(
        bad.save(&path)
            .unwrap_err()
            .to_string()
            .contains("no frames")
    );
    let mut bad = sample_set(5);
    bad.sequences[0].frames[1][4] = f64::NAN;
    assert!(
        bad.save(&path)
            .unwrap_err()
            .to_string()
            .contains("not finite")
    );
    assert!(
        SnapshotSet::default()
            .save(&path)
            .unwrap_err()
            .to_string()
            .contains("no sequences")
    );
    let _ = std::fs::remove_file(&path);
}

#[cfg(feature = "hdf5")]
#[test]
fn crom_layout_round_trips_bit_exactly() {
    let set = sample_set(8);
    let dir = tmp("crom");
    let _ = std::fs::remove_dir_all(&dir);
    romflex::io::hdf5::write_crom_dataset(&dir, &set).unwrap();
    assert!(dir.join("sim_seq_seq1/h5_f_0000000002.h5").exists());
    let back = SnapshotSet::read(&dir).unwrap();
    assert_eq!(back, set);
    // A frame whose /x differs from its sequence's is refused, naming the file.
    let other = sample_set(9);
    let dir2 = tmp("crom2");
    let _ = std::fs::remove_dir_all(&dir2);
    romflex::io::hdf5::write_crom_dataset(&dir2, &other).unwrap();
    std::fs::copy(
        dir2.join("sim_seq_seq0/h5_f_0000000000.h5"),
        dir.join("sim_seq_seq0/h5_f_0000000001.h5"),
    )
    .unwrap();
    let e = SnapshotSet::read(&dir).unwrap_err().to_string();
    assert!(e.contains("h5_f_0000000001.h5") && e.contains("/x"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&dir2);
}

#[test]
fn barycentric_transfer_reproduces_linear_fields_on_another_mesh() {
    let (_, coarse) = load(BAR);
    let fine_text = BAR.replace("cells = [10, 2, 2]", "cells = [17, 5, 3]");
    let (_, fine) = load(&fine_text);
    let map = BarycentricMap::new(&coarse.mesh, &fine.mesh.vertices).unwrap();
    assert_eq!(map.outside, 0);
    // Two linear fields per component: interpolation is exact for them.
    let lin = |x: &[f64; 3]| {
        [
            0.3 * x[0] - x[1],
            2.0 * x[2] + 0.1,
            x[0] * 0.5 + x[1] + x[2],
        ]
    };
    let cols = Mat::<f64>::from_fn(3 * coarse.mesh.num_vertices(), 1, |r, _| {
        lin(&coarse.mesh.vertices[r / 3])[r % 3]
    });
    let out = map.apply(&cols);
    for (v, x) in fine.mesh.vertices.iter().enumerate() {
        let want = lin(x);
        for d in 0..3 {
            assert!((out[(3 * v + d, 0)] - want[d]).abs() < 1e-12);
        }
    }
    // Points slightly outside are clamped onto the nearest tet, not lost.
    let outside = [[1.0 + 1e-3, 0.1, 0.1], [-0.01, 0.05, 0.2]];
    let map = BarycentricMap::new(&coarse.mesh, &outside).unwrap();
    assert_eq!(map.outside, 2);
    let out = map.apply(&cols);
    let want = lin(&[1.0, 0.1, 0.1]);
    assert!((out[(0, 0)] - want[0]).abs() < 1e-2);
}

#[test]
fn carving_removes_tets_and_their_unused_vertices() {
    let text = BAR.replace(
        "cells = [10, 2, 2] }",
        "cells = [10, 2, 2] }\ncarve = [{ min = [0.4, -1.0, -1.0], max = [0.6, 0.1, 1.0] }]",
    );
    let (_, solid) = load(BAR);
    let (_, cut) = load(&text);
    assert!(cut.mesh.num_tets() < solid.mesh.num_tets());
    for t in 0..cut.mesh.num_tets() {
        let c = cut.mesh.tet_corners(t);
        let x: Vec<f64> = (0..3)
            .map(|d| c.iter().map(|p| p[d]).sum::<f64>() / 4.0)
            .collect();
        assert!(
            !(x[0] >= 0.4 && x[0] <= 0.6 && x[1] <= 0.1),
            "tet {t} should be carved"
        );
        assert!(cut.mesh.signed_volume(t) > 0.0);
    }
    let mut used = vec![false; cut.mesh.num_vertices()];
    cut.mesh
        .tets
        .iter()
        .flatten()
        .for_each(|&v| used[v as usize] = true);
    assert!(used.iter().all(|&u| u), "no orphan vertices");
    let all = BAR.replace(
        "cells = [10, 2, 2] }",
        "cells = [10, 2, 2] }\ncarve = [{ min = [-1.0, -1.0, -1.0], max = [2.0, 2.0, 2.0] }]",
    );
    let scene = romflex::scene::Scene::from_str(&all, std::path::Path::new("c.toml")).unwrap();
    let e = romflex::scene::prepare(&scene)
        .err()
        .expect("carving everything fails")
        .to_string();
    assert!(e.contains("every tet"), "{e}");
    // A carve box with NaN or min > max is refused at load, naming it.
    for bad in [
        "min = [nan, 0.0, 0.0], max = [1.0, 1.0, 1.0]",
        "min = [0.5, 0.0, 0.0], max = [0.4, 1.0, 1.0]",
    ] {
        let text = BAR.replace(
            "cells = [10, 2, 2] }",
            &format!("cells = [10, 2, 2] }}\ncarve = [{{ {bad} }}]"),
        );
        let e = romflex::scene::Scene::from_str(&text, std::path::Path::new("c.toml")).unwrap_err();
        assert!(e.to_string().contains("mesh.carve[0]"), "{e}");
    }
}
