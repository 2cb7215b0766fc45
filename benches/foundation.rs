//! Foundation benchmark (release): stiffness assembly on a 400k-tet mesh and full-space Newton
//! step times at 10k / 50k / 150k tets. Run: `cargo bench --bench foundation`.
//! Prints one table; `--json` prints the numbers as JSON too.

use romflex::fem::{ElementGeometry, EnergyModel, Material, stiffness_matrix};
use romflex::linalg::{DofMap, Pattern};
use romflex::mesh::{TetMesh, generate};
use romflex::sim::{FullSpaceSim, SimConfig};
use std::sync::Arc;
use std::time::Instant;

const MAT: Material = Material {
    youngs: 1e6,
    poisson: 0.4,
    density: 1000.0,
};

/// A beam of about `tets` tets, 10:1:1, cells in proportion.
fn beam(tets: usize) -> TetMesh {
    let c = ((tets as f64 / 60.0).cbrt()).round().max(1.0) as usize;
    generate::box_mesh([1.0, 0.1, 0.1], [10 * c, c, c]).expect("beam")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let json = std::env::args().any(|a| a == "--json");
    let threads = rayon::current_num_threads();
    println!("romflex foundation benchmark ({threads} threads)\n");

    // Stiffness assembly: pattern (once per mesh) and numeric assembly (per call) timed apart.
    let mesh = beam(400_000);
    let t = Instant::now();
    let geom = Arc::new(ElementGeometry::new(&mesh).unwrap());
    let geom_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let pattern = Pattern::new(&mesh.tets, DofMap::all_free(mesh.num_vertices()));
    // The 3n × 3n structure is built on first use; a usable K needs it, so it is timed here.
    std::hint::black_box(pattern.symbolic().row_idx().len());
    let pattern_s = t.elapsed().as_secs_f64();
    let lame = vec![MAT.lame(); mesh.num_tets()];
    let mut assembly = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        let k = stiffness_matrix(&mesh, geom.clone(), lame.clone(), &pattern);
        assembly.push(t.elapsed().as_secs_f64());
        std::hint::black_box(k.values.len());
    }
    let assemble_s = median(assembly);
    println!(
        "K assembly, {} tets, {} vertices, {} nonzeros:",
        mesh.num_tets(),
        mesh.num_vertices(),
        pattern.nnz()
    );
    println!("  element geometry   {:8.3} s", geom_s);
    println!("  sparsity pattern   {:8.3} s   (once per mesh)", pattern_s);
    println!("  numeric assembly   {:8.3} s   (median of 5)", assemble_s);
    println!(
        "  total              {:8.3} s\n",
        geom_s + pattern_s + assemble_s
    );

    println!(
        "{:>8} {:>9} {:>12} {:>14} {:>12} {:>10}",
        "tets", "dofs", "setup s", "step median s", "newton its", "s/iter"
    );
    let mut rows = Vec::new();
    for target in [10_000, 50_000, 150_000] {
        let mesh = beam(target);
        let pinned: Vec<bool> = mesh.vertices.iter().map(|p| p[0] <= 1e-12).collect();
        let t = Instant::now();
        let mut sim = FullSpaceSim::new(
            &mesh,
            EnergyModel::StableNeoHookean,
            vec![MAT.lame(); mesh.num_tets()],
            &vec![MAT.density; mesh.num_tets()],
            &pinned,
            None,
            SimConfig {
                dt: 0.01,
                ..SimConfig::default()
            },
        )
        .unwrap();
        let setup = t.elapsed().as_secs_f64();
        let mut times = Vec::new();
        let mut iters = 0;
        let (mut asm, mut chol) = (0.0, 0.0);
        for _ in 0..5 {
            let t = Instant::now();
            let s = sim.step().unwrap();
            times.push(t.elapsed().as_secs_f64());
            iters += s.newton_iters;
            asm += s.assembly_s;
            chol += s.linear_solve_s;
        }
        let total: f64 = times.iter().sum();
        let step = median(times);
        let per_iter = total / iters as f64;
        println!(
            "{:>8} {:>9} {:>9.3} {:>14.3} {:>11.1} {:>9.4} {:>12.0} {:>12.0}",
            mesh.num_tets(),
            sim.dofs().num_dofs(),
            setup,
            step,
            iters as f64 / 5.0,
            per_iter,
            100.0 * asm / total,
            100.0 * chol / total
        );
        rows.push(serde_json::json!({"tets": mesh.num_tets(), "dofs": sim.dofs().num_dofs(), "setup_s": setup, "step_median_s": step, "newton_iters_per_step": iters as f64 / 5.0, "s_per_iter": per_iter}));
    }
    if json {
        println!(
            "{}",
            serde_json::json!({"threads": threads, "assembly": {"tets": mesh.num_tets(), "geometry_s": geom_s, "pattern_s": pattern_s, "numeric_s": assemble_s}, "newton": rows})
        );
    }
}
