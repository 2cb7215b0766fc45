//! Eigenmode benchmark (release): 16 skinning and 16 displacement modes on real meshes (when
//! ../shared/data is present) and generated cubes of ~48k, ~160k and ~410k tets, with the
//! assembly / factorization / eigensolve split and the Cholesky factor's memory, and the same
//! computation with AMD orderings (`ROMFLEX_ORDERING=amd`, the factorization before nested
//! dissection) as an in-process baseline.
//! Run: `cargo bench --bench modes [-- FILTER…]`; with filters, only rows whose mesh or kind
//! name contains every one of them run (e.g. `-- "cube 41" skinning`).
//! SciPy eigsh (ARPACK shift-invert + SuperLU) on this machine, from the issue: skinning
//! 2.7 / 8.9 / 17 s, displacement 11 / 55 / 298 s at 48k / 159k / 413k tets.

use romflex::fem::{Material, MaterialField};
use romflex::mesh::{TetMesh, ValidationOptions, generate, io::load_mesh};
use romflex::subspace::{ModeKind, ModeOptions, compute_modes};
use std::path::Path;
use std::time::Instant;

fn main() {
    let mat = Material {
        youngs: 1e5,
        poisson: 0.4,
        density: 1000.0,
    };
    let mut meshes: Vec<(String, TetMesh)> = Vec::new();
    for name in ["knight_10k", "bunny_50k"] {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join(format!("../shared/data/meshes/{name}.mesh"));
        match load_mesh(&p, ValidationOptions::default()) {
            Ok((l, _)) => meshes.push((name.into(), l.mesh)),
            Err(_) => eprintln!("SKIP {name}: ../shared/data not present"),
        }
    }
    for c in [20usize, 30, 41] {
        meshes.push((
            format!("cube {c}³"),
            generate::box_mesh([1.0, 1.0, 1.0], [c, c, c]).unwrap(),
        ));
    }
    println!(
        "{:<12} {:>8} {:>13} {:>4} {:>10} {:>10} {:>11} {:>9} {:>10} {:>10} {:>8} {:>8} {:>6}",
        "mesh",
        "tets",
        "kind",
        "m",
        "assembly",
        "factor",
        "eigensolve",
        "total s",
        "factor MB",
        "max resid",
        "Op x",
        "AMD s",
        "ratio"
    );
    // `cargo bench` passes `--bench` to the binary; every other argument is a filter.
    let filters: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let selected = |name: &str, kind: &str| {
        filters
            .iter()
            .all(|f| name.contains(f.as_str()) || kind.contains(f.as_str()))
    };
    for (name, mesh) in &meshes {
        let mats = MaterialField::uniform(mat, mesh.num_tets());
        for kind in [ModeKind::Skinning, ModeKind::Displacement] {
            let kind_name = format!("{kind:?}").to_lowercase();
            if !selected(name, &kind_name) {
                continue;
            }
            let run = || {
                let t = Instant::now();
                let m = compute_modes(
                    mesh,
                    &mats,
                    &ModeOptions {
                        kind,
                        mass: romflex::sim::MassKind::Lumped,
                        count: 16,
                        pinned: None,
                        rig: None,
                    },
                )
                .unwrap();
                (m, t.elapsed().as_secs_f64())
            };
            let (m, total) = run();
            // Baseline in the same process: AMD orderings everywhere (the factorization before
            // nested dissection), skipped for the 413k-tet displacement cube (~90 s more).
            let baseline = (kind == ModeKind::Skinning || mesh.num_tets() < 300_000).then(|| {
                // SAFETY: no other thread reads the environment here (the pool is idle between
                // runs).
                unsafe { std::env::set_var("ROMFLEX_ORDERING", "amd") };
                let (_, amd_total) = run();
                unsafe { std::env::remove_var("ROMFLEX_ORDERING") };
                amd_total
            });
            let p = &m.pairs;
            println!(
                "{:<12} {:>8} {:>13} {:>4} {:>10.3} {:>10.3} {:>11.3} {:>9.3} {:>10.0} {:>10.1e} {:>8} {:>8} {:>6}",
                name,
                mesh.num_tets(),
                kind_name,
                16,
                m.assembly_s,
                p.factorization_s,
                p.eigensolve_s,
                total,
                p.factor_len as f64 * 8.0 / 1e6,
                p.residuals.iter().copied().fold(0.0, f64::max),
                p.operator_applications,
                baseline.map_or("-".into(), |b| format!("{b:.3}")),
                baseline.map_or("-".into(), |b| format!("{:.2}", total / b)),
            );
        }
    }
}
