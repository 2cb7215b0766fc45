//! CROM's online step against the full-space step on the same ≥ 40k-tet mesh (release, no
//! training needed): a bar of 51,840 tets, a CROM decoder (3 + r) → 64×5 → 3 with random
//! weights (the step's cost depends on the network's shape and the stencil, not on what it
//! learned; iterations may differ for a trained model), r = 4 and 8, 50 and 100 sample
//! clusters. Prints ms per step, the stencil size and the ratio to a full-space step.
//! Run: `cargo bench --bench crom`.

use romflex::crom::scene::latent_sim;
use romflex::scene::{Scene, prepare};
use romflex_training::{Activation, CromWeights, DenseLayer};
use std::path::Path;
use std::time::Instant;

const SCENE: &str = r#"
[mesh]
box = { size = [1.0, 0.2, 0.2], cells = [60, 12, 12] }
[material]
model = "arap"
youngs = 1e5
poisson = 0.3
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
dt = 0.01
steps = 10
max_iters = 10
gravity = [0.0, 0.0, -9.81]
"#;

fn random_decoder(r: usize) -> CromWeights {
    let mut s = 7u64;
    let mut uniform = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 40) as f64 / (1u64 << 24) as f64) * 2.0 - 1.0
    };
    let sizes = [3 + r, 64, 64, 64, 64, 64, 3];
    let decoder = sizes
        .windows(2)
        .map(|io| DenseLayer {
            inputs: io[0],
            outputs: io[1],
            weight: (0..io[0] * io[1])
                .map(|_| (uniform() / (io[0] as f64).sqrt()) as f32)
                .collect(),
            bias: (0..io[1]).map(|_| (0.1 * uniform()) as f32).collect(),
        })
        .collect();
    CromWeights {
        latent: r,
        activation: Activation::Elu,
        center: [0.5, 0.1, 0.1],
        scale: 2.0,
        displacement_scale: 0.01,
        decoder,
        encoder: None,
        frame: None,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let scene = Scene::from_str(SCENE, Path::new("crom_bench.toml")).unwrap();
    let body = prepare(&scene).unwrap();
    let config = scene.spec.sim_config();
    let mut full = body.full_space_sim(config).unwrap();
    let full_ms = median(
        (0..3)
            .map(|_| {
                let t = Instant::now();
                full.step().unwrap();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    );
    println!(
        "mesh: {} vertices, {} tets; full space {full_ms:.0} ms/step (median of 3)",
        body.mesh.num_vertices(),
        body.mesh.num_tets()
    );
    println!(
        "{:>3} {:>8} {:>8} {:>10} {:>10} {:>8} {:>10}",
        "r", "samples", "stencil", "precomp s", "ms/step", "iters", "speed-up"
    );
    for r in [4, 8] {
        for samples in [50, 100] {
            let t = Instant::now();
            let (mut sim, build) =
                latent_sim(&body, &random_decoder(r), samples, 0, config).unwrap();
            let precompute = t.elapsed().as_secs_f64();
            let mut times = Vec::new();
            let mut iterations = 0;
            for _ in 0..20 {
                let t = Instant::now();
                iterations += sim.step().unwrap().iterations;
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let ms = median(times);
            // One decode of the stencil with its Jacobians, the core of an iteration.
            let decoder = romflex::crom::NeuralDecoder::new(
                random_decoder(r),
                body.mesh.vertices.clone(),
                Some(&body.pinned),
            )
            .unwrap();
            let q = sim.latent().to_vec();
            let mut jac = vec![0.0; 3 * r * sim.stencil().len()];
            let t = Instant::now();
            for _ in 0..20 {
                romflex::crom::LatentDecoder::decode_many(
                    &decoder,
                    sim.stencil(),
                    &q,
                    Some(&mut jac),
                );
            }
            eprintln!(
                "  decode with Jacobians: {:.3} ms",
                t.elapsed().as_secs_f64() * 1e3 / 20.0
            );
            println!(
                "{r:>3} {:>8} {:>8} {precompute:>10.2} {ms:>10.2} {:>8.1} {:>9.0}×",
                build.samples,
                build.stencil,
                iterations as f64 / 20.0,
                full_ms / ms
            );
        }
    }
}
