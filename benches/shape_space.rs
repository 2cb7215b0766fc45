//! Shape-space eigenfunctions against the FEM eigensolver (release). For each trained family
//! (default: every `data/shape_space/*_field.json`): five held-out members β (interior points of
//! the range, none a training sample: training draws β continuously), a mesh of each generated
//! by the crate, and per member the field's Ritz eigenvalues against the FEM skinning
//! eigenvalues of that mesh (relative error, worst of modes 1–8 and of 1–15), the largest
//! subspace angle per (near-)degenerate group, and the time of evaluating the field plus its
//! Ritz step against the eigensolve. For boxes, also the analytic Neumann eigenvalues. Then the
//! evaluation speed at 50k points.
//! Run: `cargo bench --bench shape_space [-- --model FILE ...] [--cells N] [--functions M]
//! [--refine L] [--json OUT]` (default: 48 cells along the longest side, the 16 lowest
//! functions; `--refine` halves every edge L times, e.g. for a deformed mesh, whose own
//! resolution is fixed).

use romflex::fem::{Material, MaterialField};
use romflex::shape_space::{
    LoadedFamily, ShapeFamily, SpectrumComparison, Transfer, box_laplace_eigenvalues, compare,
    continuous_ritz, evaluate, fem_spectrum, field_modes, load_field,
};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

/// One transfer of the field onto a member's mesh against its FEM spectrum.
#[derive(Serialize)]
struct TransferRow {
    transfer: Transfer,
    worst_first8: f64,
    worst_all: f64,
    /// Largest subspace angle over the groups within modes 1–8, and over all uncut groups.
    worst_angle_first8_deg: f64,
    worst_angle_deg: f64,
    /// Evaluating the field (and projecting it) plus the Ritz step.
    field_s: f64,
    relative_error: Vec<f64>,
    /// (first, last, largest angle) per group; no angle for a group cut at m.
    angles: Vec<(usize, usize, Option<f64>)>,
}

impl TransferRow {
    fn of(transfer: Transfer, c: &SpectrumComparison) -> Self {
        let worst = |to: usize| {
            c.relative_error[1..to.min(c.relative_error.len())]
                .iter()
                .fold(0.0f64, |a, e| a.max(e.abs()))
        };
        let angle_upto = |last: usize| {
            c.groups
                .iter()
                .filter(|g| g.first > 0 && g.last <= last)
                .filter_map(|g| g.angle_deg)
                .fold(0.0f64, f64::max)
        };
        TransferRow {
            transfer,
            worst_first8: worst(9),
            worst_all: worst(c.relative_error.len()),
            worst_angle_first8_deg: angle_upto(8),
            worst_angle_deg: angle_upto(usize::MAX),
            field_s: c.field_s,
            relative_error: c.relative_error.clone(),
            angles: c
                .groups
                .iter()
                .map(|g| (g.first, g.last, g.angle_deg))
                .collect(),
        }
    }
}

#[derive(Serialize)]
struct MemberRow {
    model: String,
    beta: Vec<f64>,
    vertices: usize,
    /// The field's vertex values, and its elliptic projection onto the mesh.
    nodal: TransferRow,
    projection: TransferRow,
    /// Boxes: the field's continuum Ritz values against the analytic Neumann eigenvalues
    /// (worst relative error over modes 1–8 and 1–15).
    field_vs_analytic: Option<(f64, f64)>,
    /// Worst relative error of the FEM eigenvalues against the analytic ones (boxes).
    fem_vs_analytic: Option<f64>,
    fem_s: f64,
}

fn members(params: &[(&str, f64, f64)]) -> Vec<Vec<f64>> {
    // Five interior points: a line for one parameter, a centred five-point design for two.
    let at = |p: &(&str, f64, f64), t: f64| p.1 + t * (p.2 - p.1);
    match params.len() {
        1 => [0.1, 0.3, 0.5, 0.7, 0.9]
            .iter()
            .map(|&t| vec![at(&params[0], t)])
            .collect(),
        _ => [(0.5, 0.5), (0.2, 0.2), (0.8, 0.2), (0.2, 0.8), (0.8, 0.8)]
            .iter()
            .map(|&(s, t)| {
                params
                    .iter()
                    .enumerate()
                    .map(|(i, p)| at(p, if i % 2 == 0 { s } else { t }))
                    .collect()
            })
            .collect(),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut models: Vec<PathBuf> = Vec::new();
    let mut cells = 48usize;
    let mut functions = 16usize;
    let mut refine = 0usize;
    let mut json: Option<PathBuf> = None;
    let mut i = 1;
    while i < args.len() {
        match args[i].as_str() {
            "--model" => {
                models.push(PathBuf::from(&args[i + 1]));
                i += 1;
            }
            "--cells" => {
                cells = args[i + 1].parse().expect("--cells N");
                i += 1;
            }
            "--refine" => {
                refine = args[i + 1].parse().expect("--refine LEVELS");
                i += 1;
            }
            "--functions" => {
                functions = args[i + 1].parse().expect("--functions M");
                i += 1;
            }
            "--json" => {
                json = Some(PathBuf::from(&args[i + 1]));
                i += 1;
            }
            _ => {}
        }
        i += 1;
    }
    if models.is_empty() {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/shape_space");
        let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
            .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        found.retain(|p| p.to_string_lossy().ends_with("_field.json"));
        found.sort();
        models = found;
    }
    let material = Material {
        youngs: 1e5,
        poisson: 0.3,
        density: 1000.0,
    };
    let mut rows = Vec::new();
    println!(
        "{:<16} {:<15} {:>6} {:<10} {:>8} {:>8} {:>7} {:>7} {:>14} {:>8} {:>14} {:>8} {:>7}",
        "model",
        "beta",
        "verts",
        "transfer",
        "err 1-8",
        "err all",
        "ang 1-8",
        "ang all",
        "anl 1-8/all",
        "FEM/anl",
        "cont/FEM",
        "field s",
        "FEM s"
    );
    for path in &models {
        let field = load_field(path).expect("model");
        let family = LoadedFamily::of_model(&field, path).expect("family");
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        for beta in members(&family.family.parameters()) {
            let mut mesh = family.mesh(&beta, cells).expect("mesh");
            for _ in 0..refine {
                mesh = romflex::mesh::refine::refine(&mesh);
            }
            let mats = MaterialField::uniform(material, mesh.num_tets());
            let used = functions.min(field.functions);
            let fem = fem_spectrum(&mesh, &mats, used).expect("eigensolve");
            let [nodal, projection] = [Transfer::Nodal, Transfer::Projection].map(|t| {
                let fm = field_modes(&field, &mesh, &mats, &beta, t).expect("field modes");
                (t, compare(&fm, &fem, &beta).expect("compare"))
            });
            let c = &nodal.1;
            // H_w = (4μ + λ) × Laplacian for a homogeneous material: the analytic Neumann
            // eigenvalues scale by (4μ + λ)/ρ.
            let (fem_vs_analytic, field_vs_analytic) = match &family.family {
                ShapeFamily::Box { .. } => {
                    let (lo, hi) = mesh.bounding_box();
                    let size = [0, 1, 2].map(|d| hi[d] - lo[d]);
                    let s = material.lame().block_trace_weight() / material.density;
                    let exact = box_laplace_eigenvalues(size, c.fem.len());
                    let fem = (1..c.fem.len())
                        .map(|i| (c.fem[i] / (s * exact[i]) - 1.0).abs())
                        .fold(0.0, f64::max);
                    let mut rng = romflex::rng::SplitMix64(1);
                    let cubature = family.sample(&beta, 40_000, &mut rng).expect("cubature");
                    let (ritz, _) = continuous_ritz(&field, &cubature, &beta).expect("ritz");
                    let worst = |to: usize| {
                        (1..to.min(used))
                            .map(|i| (ritz[i] / exact[i] - 1.0).abs())
                            .fold(0.0, f64::max)
                    };
                    (Some(fem), Some((worst(9), worst(used))))
                }
                _ => (None, None),
            };
            // The field's Ritz values in the continuum (no mesh) against the FEM eigenvalues:
            // how much of the mesh comparison's error is the field's and how much its nodal
            // interpolant's on this mesh.
            let continuum_vs_fem = {
                let mut rng = romflex::rng::SplitMix64(2);
                let cubature = family.sample(&beta, 40_000, &mut rng).expect("cubature");
                let (ritz, _) = continuous_ritz(&field, &cubature, &beta).expect("ritz");
                let s = material.lame().block_trace_weight() / material.density;
                let worst = |to: usize| {
                    (1..to.min(used).min(c.fem.len()))
                        .map(|i| (s * ritz[i] / c.fem[i] - 1.0).abs())
                        .fold(0.0, f64::max)
                };
                (worst(9), worst(used))
            };
            for (transfer, c) in [&nodal, &projection] {
                let row = TransferRow::of(*transfer, c);
                println!(
                    "{:<16} {:<15} {:>6} {:<10} {:>7.2}% {:>7.2}% {:>7.1} {:>7.1} {:>14} {:>8} {:>14} {:>8.3} {:>7.3}",
                    name.trim_end_matches("_field"),
                    format!("{:.3?}", beta),
                    c.vertices,
                    format!("{transfer:?}").to_lowercase(),
                    100.0 * row.worst_first8,
                    100.0 * row.worst_all,
                    row.worst_angle_first8_deg,
                    row.worst_angle_deg,
                    field_vs_analytic.map_or("-".into(), |(a, b)| format!(
                        "{:.2}%/{:.2}%",
                        100.0 * a,
                        100.0 * b
                    )),
                    fem_vs_analytic.map_or("-".into(), |e| format!("{:.2}%", 100.0 * e)),
                    format!(
                        "{:.2}%/{:.2}%",
                        100.0 * continuum_vs_fem.0,
                        100.0 * continuum_vs_fem.1
                    ),
                    c.field_s,
                    c.fem_s
                );
            }
            rows.push(MemberRow {
                model: name.clone(),
                beta: beta.clone(),
                vertices: c.vertices,
                nodal: TransferRow::of(nodal.0, &nodal.1),
                projection: TransferRow::of(projection.0, &projection.1),
                field_vs_analytic,
                fem_vs_analytic,
                fem_s: c.fem_s,
            });
        }
        // Evaluation speed: the field at 50k points of the middle member (cubature points: a
        // deformed mesh has its own vertex count).
        let params = family.family.parameters();
        let mid: Vec<f64> = params.iter().map(|p| 0.5 * (p.1 + p.2)).collect();
        let mut rng = romflex::rng::SplitMix64(3);
        let points = family
            .sample(&mid, 50_000, &mut rng)
            .expect("points")
            .points;
        // 21 evaluations: a shared machine's noise moves single runs by 10-20 %.
        let mut times = Vec::new();
        for _ in 0..21 {
            let t = Instant::now();
            std::hint::black_box(evaluate(&field, &points, &mid).expect("evaluate"));
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        println!(
            "{name}: the network's {} functions at {} points in {:.1} ms (median of 21, fastest {:.1} ms, {} threads)",
            field.functions,
            points.len(),
            1e3 * times[10],
            1e3 * times[0],
            rayon::current_num_threads()
        );
    }
    if let Some(p) = json {
        std::fs::write(&p, serde_json::to_string_pretty(&rows).unwrap()).unwrap();
        println!("json: {}", p.display());
    }
}
