//! Static cantilever against Euler–Bernoulli theory: L = 1, square section h = 0.1, E = 1e8,
//! ν = 0.4, ρ = 1000, g = 9.81, clamped at x = 0, linear material. The tip deflection must
//! converge toward δ = qL⁴/(8EI) as the mesh is refined (linear tets are too stiff on coarse
//! meshes, so the deflection grows toward the analytic value).

use romflex::scene::Scene;
use std::path::Path;

fn tip_deflection(cells: [usize; 3]) -> f64 {
    let text = format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.1, 0.1], cells = [{}, {}, {}] }}
[material]
model = "linear"
youngs = 1e8
poisson = 0.4
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
kind = "static"
gravity = [0.0, 0.0, -9.81]
"#,
        cells[0], cells[1], cells[2]
    );
    let scene = Scene::from_str(&text, Path::new("cantilever.toml")).unwrap();
    let prep = romflex::scene::prepare(&scene).unwrap();
    let mut sim = prep.full_space_sim(scene.spec.sim_config()).unwrap();
    let stats = sim.solve_static().unwrap();
    assert!(stats.converged, "{stats:?}");
    let u = sim.displacement();
    let tip: Vec<usize> = (0..prep.mesh.num_vertices())
        .filter(|&v| prep.mesh.vertices[v][0] > 1.0 - 1e-9)
        .collect();
    -tip.iter().map(|&v| u[3 * v + 2]).sum::<f64>() / tip.len() as f64
}

#[test]
fn static_cantilever_converges_to_euler_bernoulli() {
    let (e, h, l, rho, g): (f64, f64, f64, f64, f64) = (1e8, 0.1, 1.0, 1000.0, 9.81);
    let q = rho * g * h * h;
    let inertia = h.powi(4) / 12.0;
    let analytic = q * l.powi(4) / (8.0 * e * inertia);
    let levels = [[20, 2, 2], [40, 4, 4], [80, 8, 8], [160, 16, 16]];
    let mut errors = Vec::new();
    for cells in levels {
        let d = tip_deflection(cells);
        let rel = (d - analytic).abs() / analytic;
        eprintln!(
            "cells {cells:?} ({} tets): tip {d:.6e}, Euler–Bernoulli {analytic:.6e}, rel. error {rel:.4}",
            6 * cells.iter().product::<usize>()
        );
        errors.push(rel);
    }
    for w in errors.windows(2) {
        assert!(
            w[1] < w[0],
            "error does not fall under refinement: {errors:?}"
        );
    }
    assert!(
        *errors.last().unwrap() < 0.05,
        "finest mesh is {:.1}% off Euler–Bernoulli",
        100.0 * errors.last().unwrap()
    );
}
