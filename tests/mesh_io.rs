//! Mesh readers, writers, generators and validation: real meshes in every format, round
//! trips, and independent geometric checks of the outputs.

mod common;
use romflex::mesh::io::{gmsh, load_mesh, medit, obj, read_mesh, tetgen, vtu};
use romflex::mesh::{
    TetMesh, ValidationOptions, boundary_faces, connected_components, generate, validate,
};
use std::path::{Path, PathBuf};

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("romflex-test-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Writes `mesh` in every supported format and checks each reads back identically.
fn assert_round_trips(mesh: &TetMesh, dir: &Path) {
    let write = |name: &str, bytes: &[u8]| {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    let (node, ele) = tetgen::write(mesh, None);
    write("m.node", node.as_bytes());
    let files = [
        write("m.mesh", medit::write(mesh, None).as_bytes()),
        write("m22.msh", gmsh::write_v22_ascii(mesh).as_bytes()),
        write("m22b.msh", &gmsh::write_v22_binary(mesh)),
        write("m41.msh", gmsh::write_v41_ascii(mesh).as_bytes()),
        write("m.ele", ele.as_bytes()),
    ];
    for f in files {
        let back = read_mesh(&f)
            .unwrap_or_else(|e| panic!("{}: {e}", f.display()))
            .mesh;
        assert_eq!(back.tets, mesh.tets, "{}", f.display());
        assert!(
            back.vertices
                .iter()
                .zip(&mesh.vertices)
                .all(|(a, b)| a == b),
            "{}: coordinates are not bit-exact",
            f.display()
        );
    }
}

fn surface_volume(faces: &[[u32; 3]], x: &[[f64; 3]]) -> f64 {
    // Divergence theorem: V = Σ (a · (b × c)) / 6 over outward triangles.
    faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|v| x[v as usize]);
            (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                + a[2] * (b[0] * c[1] - b[1] * c[0]))
                / 6.0
        })
        .sum()
}

#[test]
fn real_medit_meshes_counts_volume_and_every_format() {
    for (name, nv, nt) in [
        ("octopus_1k.mesh", 452, 1140),
        ("knight_10k.mesh", 2507, 10527),
        ("bunny_50k.mesh", 11282, 47584),
    ] {
        let Some(path) = common::shared_data(&format!("meshes/{name}")) else {
            continue;
        };
        let (loaded, report) = load_mesh(&path, ValidationOptions::default()).unwrap();
        let m = &loaded.mesh;
        assert_eq!((m.num_vertices(), m.num_tets()), (nv, nt), "{name}");
        assert_eq!(report.components, 1);
        assert_eq!(report.flipped_tets, 0);
        let vol = m.total_volume();
        assert!(vol > 0.0);
        // The boundary surface encloses exactly the tets' volume and is outward oriented.
        let sv = surface_volume(&boundary_faces(m), &m.vertices);
        assert!(
            (sv - vol).abs() <= 1e-10 * vol,
            "{name}: surface volume {sv} vs {vol}"
        );
        assert_round_trips(m, &tmpdir(name));
    }
}

#[test]
fn cd_fish_binary_gmsh_reads_with_documented_counts() {
    let Some(path) = common::shared_data("cd_fish/cd_fish.msh") else {
        return;
    };
    let (loaded, report) = load_mesh(&path, ValidationOptions::default()).unwrap();
    let m = &loaded.mesh;
    assert_eq!((m.num_vertices(), m.num_tets()), (10000, 42205));
    assert_eq!(report.flipped_tets, 0);
    assert!(
        (m.total_volume() - 49.994).abs() < 5e-4,
        "volume {}",
        m.total_volume()
    );
    let faces = boundary_faces(m);
    assert_eq!(faces.len(), 9474);
    let (lo, hi) = m.bounding_box();
    assert!((lo[0] + 3.458).abs() < 1e-3 && (hi[2] - 2.396).abs() < 1e-3);
    assert_round_trips(m, &tmpdir("fish"));
}

#[test]
fn generated_box_and_cylinder_are_valid_and_have_the_right_volume() {
    let b = generate::box_mesh([2.0, 0.5, 0.25], [8, 3, 2]).unwrap();
    assert_eq!(b.num_tets(), 6 * 8 * 3 * 2);
    assert_eq!(b.num_vertices(), 9 * 4 * 3);
    assert!((0..b.num_tets()).all(|t| b.signed_volume(t) > 0.0));
    assert!((b.total_volume() - 0.25).abs() < 1e-14);
    // 2 triangles per boundary quad: 2·(2·(8·3 + 8·2 + 3·2)).
    assert_eq!(boundary_faces(&b).len(), 4 * (8 * 3 + 8 * 2 + 3 * 2));

    let (r, l) = (0.3, 2.0);
    let c = generate::cylinder_mesh(r, l, [10, 4]).unwrap();
    let vols: Vec<f64> = (0..c.num_tets()).map(|t| c.signed_volume(t)).collect();
    let min = vols.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(
        min > 1e-3 * vols.iter().sum::<f64>() / vols.len() as f64,
        "degenerate cylinder tet ({min})"
    );
    // A 32-gon inscribed in the circle: area = 16 sin(2π/32) r².
    let polygon = 16.0 * (2.0 * std::f64::consts::PI / 32.0).sin() * r * r * l;
    assert!(
        (c.total_volume() - polygon).abs() < 1e-12,
        "{} vs {polygon}",
        c.total_volume()
    );
    let faces = boundary_faces(&c);
    assert!((surface_volume(&faces, &c.vertices) - c.total_volume()).abs() < 1e-12);
    assert_eq!(connected_components(&c).1, 1);
    assert!(generate::box_mesh([1.0, 1.0, 1.0], [0, 1, 1]).is_err());
    assert!(generate::cylinder_mesh(-1.0, 1.0, [1, 1]).is_err());
}

#[test]
fn obj_boundary_is_a_closed_outward_surface() {
    let b = generate::box_mesh([1.0, 1.0, 1.0], [3, 3, 3]).unwrap();
    let text = obj::write_boundary(&b, &b.vertices);
    let verts: Vec<[f64; 3]> = text
        .lines()
        .filter_map(|l| l.strip_prefix("v "))
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    let faces: Vec<[u32; 3]> = text
        .lines()
        .filter_map(|l| l.strip_prefix("f "))
        .map(|l| {
            let v: Vec<u32> = l
                .split_whitespace()
                .map(|t| t.parse::<u32>().unwrap() - 1)
                .collect();
            [v[0], v[1], v[2]]
        })
        .collect();
    assert!((surface_volume(&faces, &verts) - 1.0).abs() < 1e-14);
    // Closed 2-manifold of genus 0: V − E + F = 2.
    let mut edges: Vec<(u32, u32)> = faces
        .iter()
        .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
        .map(|(a, b)| (a.min(b), a.max(b)))
        .collect();
    edges.sort();
    edges.dedup();
    assert_eq!(
        verts.len() as i64 - edges.len() as i64 + faces.len() as i64,
        2
    );
}

#[test]
fn vtu_arrays_decode_to_the_written_data() {
    use base64::Engine as _;
    let b = generate::box_mesh([1.0, 1.0, 1.0], [2, 1, 1]).unwrap();
    let disp: Vec<[f64; 3]> = (0..b.num_vertices())
        .map(|i| [i as f64, 0.5, -1.0])
        .collect();
    let youngs = vec![3.0; b.num_tets()];
    let text = vtu::write(
        &b,
        &b.vertices,
        &[vtu::Field::Vector("displacement", &disp)],
        &[vtu::Field::Scalar("youngs", &youngs)],
    );
    assert!(text.starts_with("<?xml") && text.trim_end().ends_with("</VTKFile>"));
    let decode = |name: &str| -> Vec<u8> {
        let start = text.find(&format!("Name=\"{name}\"")).unwrap();
        let body = &text[start..];
        let b64 = &body[body.find('>').unwrap() + 1..body.find("</DataArray>").unwrap()];
        let raw = base64::engine::general_purpose::STANDARD
            .decode(b64)
            .unwrap();
        let len = u64::from_le_bytes(raw[..8].try_into().unwrap()) as usize;
        assert_eq!(len, raw.len() - 8);
        raw[8..].to_vec()
    };
    let f64s = |bytes: Vec<u8>| {
        bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect::<Vec<_>>()
    };
    assert_eq!(
        f64s(decode("displacement")),
        disp.iter().flatten().copied().collect::<Vec<_>>()
    );
    assert_eq!(
        f64s(decode("Points")),
        b.vertices.iter().flatten().copied().collect::<Vec<_>>()
    );
    let conn: Vec<i64> = decode("connectivity")
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(
        conn,
        b.tets
            .iter()
            .flatten()
            .map(|&v| v as i64)
            .collect::<Vec<_>>()
    );
    assert_eq!(decode("types"), vec![10u8; b.num_tets()]);
}

fn two_tets() -> TetMesh {
    TetMesh::new(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 1.0, 1.0],
            [9.0, 9.0, 9.0],
        ],
        vec![[0, 1, 2, 3], [1, 3, 2, 4]],
    )
    .unwrap()
}

#[test]
fn validation_reorients_removes_and_reports() {
    let mut m = two_tets();
    // Tet 1 as given is inverted.
    assert!(m.signed_volume(1) < 0.0);
    let err = validate(&mut m.clone(), ValidationOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("inverted") && err.contains("--reorient"),
        "{err}"
    );
    let report = validate(&mut m, ValidationOptions { reorient: true }).unwrap();
    assert_eq!(report.flipped_tets, 1);
    assert_eq!(report.removed_vertices, 1);
    assert_eq!(m.num_vertices(), 5);
    assert!((0..2).all(|t| m.signed_volume(t) > 0.0));

    let mut split = generate::box_mesh([1.0, 1.0, 1.0], [1, 1, 1]).unwrap();
    let off = split.num_vertices() as u32;
    let copy: Vec<[f64; 3]> = split
        .vertices
        .iter()
        .map(|p| [p[0] + 5.0, p[1], p[2]])
        .collect();
    split.vertices.extend(copy);
    let t2: Vec<[u32; 4]> = split.tets.iter().map(|t| t.map(|v| v + off)).collect();
    split.tets.extend(t2);
    let report = validate(&mut split, ValidationOptions::default()).unwrap();
    assert_eq!(report.components, 2);
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("2 disconnected components"))
    );
}

#[test]
fn validation_rejects_what_would_make_fem_wrong() {
    let cases: Vec<(TetMesh, &str)> = vec![
        (
            {
                let mut m = two_tets();
                m.vertices[0][1] = f64::NAN;
                m
            },
            "non-finite",
        ),
        (
            {
                let mut m = two_tets();
                m.tets[0] = [0, 1, 1, 3];
                m
            },
            "repeats vertex",
        ),
        (
            {
                let mut m = two_tets();
                m.vertices[3] = [0.5, 0.5, 0.0];
                m
            },
            "zero volume",
        ),
        (
            TetMesh {
                vertices: vec![[0.0; 3]],
                tets: vec![],
            },
            "no tetrahedra",
        ),
        (
            TetMesh {
                vertices: vec![[0.0; 3]; 3],
                tets: vec![[0, 1, 2, 7]],
            },
            "only 3 vertices",
        ),
    ];
    for (mut m, want) in cases {
        let e = validate(&mut m, ValidationOptions { reorient: true })
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "expected `{want}` in `{e}`");
    }
    // A sliver (0.5° dihedral, like TetGen's) is legal.
    let mut sliver = TetMesh::new(
        vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.4, 0.4, 0.004],
        ],
        vec![[0, 1, 2, 3]],
    )
    .unwrap();
    validate(&mut sliver, ValidationOptions::default()).unwrap();
}
