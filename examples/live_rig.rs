//! The builder API end to end, no scene file: a soft bar from arrays, a two-bone rig from
//! per-vertex weights, skinning eigenmodes, clusters, and a reduced simulation driven frame by
//! frame with live bone transforms (as an interactive viewer would), with a push on the tip
//! for a few frames. Checked against the full-space simulator driven by the same poses.
//!
//! `cargo run --release --example live_rig`

use romflex::body::{Body, Leak};
use romflex::fem::Material;
use romflex::rig::{Affine, pose_to_coordinates};
use romflex::sim::{MassKind, SimConfig, StepInput};
use romflex::subspace::ModeKind;
use std::time::Instant;

fn main() -> romflex::Result<()> {
    // Plain arrays, as a user's own mesher would hand them over.
    let box_mesh = romflex::mesh::generate::box_mesh([1.0, 0.2, 0.2], [20, 4, 4])?;
    let (vertices, tets) = (box_mesh.vertices, box_mesh.tets);
    let n = vertices.len();
    // Bone 0 holds the left end, bone 1 the right: weights blend linearly along the bar.
    let weights = faer::Mat::from_fn(n, 2, |v, b| {
        let s = vertices[v][0].clamp(0.0, 1.0);
        if b == 0 { 1.0 - s } else { s }
    });
    let body = Body::builder(vertices, tets)?
        .material(Material {
            youngs: 3e3,
            poisson: 0.0,
            density: 1e3,
        })?
        .rig(weights, None, Leak::DiffusionTime(0.05f64.powi(2)))?
        .build()?;
    let config = SimConfig {
        dt: 0.01,
        gravity: [0.0; 3],
        ..Default::default()
    };

    let t0 = Instant::now();
    let modes = body.eigenmodes(ModeKind::Skinning, 12, MassKind::Lumped, None)?;
    let clusters = body.clusters(&modes, 50, 0)?;
    let mut reduced = body.reduced_sim(modes.basis.clone(), &clusters, config)?;
    let precompute = t0.elapsed().as_secs_f64();
    let mut full = body.full_space_sim(config)?;

    // The right bone swings about the bar's left end, as a dragged handle would.
    let pose = |t: f64| -> Vec<f64> {
        let a = 0.5 * (2.0 * std::f64::consts::PI * t / 0.6).sin().powi(2) * (t < 0.9) as u8 as f64;
        let (c, s) = (a.cos(), a.sin());
        let pivot = [0.0, 0.1, 0.1];
        // Rotation about y through the pivot: x ↦ R (x − c) + c.
        let r = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]];
        let turn: Affine = std::array::from_fn(|i| {
            let t = pivot[i] - (0..3).map(|j| r[i][j] * pivot[j]).sum::<f64>();
            [r[i][0], r[i][1], r[i][2], t]
        });
        pose_to_coordinates(&[romflex::rig::IDENTITY, turn])
    };
    let mut push = vec![0.0; 3 * n];
    let tip: Vec<usize> = (0..n)
        .filter(|&v| body.mesh.vertices[v][0] > 0.999)
        .collect();
    for &v in &tip {
        push[3 * v + 1] = 2.0 / tip.len() as f64;
    }

    let steps = 150;
    let mut step_s = Vec::with_capacity(steps);
    let (mut err2, mut size2) = (0.0, 0.0);
    for s in 0..steps {
        let p = pose((s + 1) as f64 * config.dt);
        let input = StepInput {
            rig: Some(&p),
            forces: (s < 10).then_some(push.as_slice()),
        };
        let t = Instant::now();
        reduced.step_with(input)?;
        step_s.push(t.elapsed().as_secs_f64());
        full.step_with(input)?;
        // Error of the secondary motion relative to its size (the rig part is shared).
        let (ur, uf) = (
            reduced.secondary_displacement(),
            full.secondary_displacement(),
        );
        err2 += ur
            .iter()
            .zip(&uf)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>();
        size2 += uf.iter().map(|b| b * b).sum::<f64>();
    }
    step_s.sort_by(f64::total_cmp);
    let tip_y = reduced.positions()[3 * tip[0] + 1] - body.mesh.vertices[tip[0]][1];
    println!("live-rig bar: {n} vertices, {} tets", body.mesh.num_tets());
    println!(
        "reduced: {} dofs, {} clusters, precompute {precompute:.3} s, median step {:.3} ms",
        reduced.dim(),
        reduced.num_clusters(),
        1e3 * step_s[steps / 2]
    );
    let rel = (err2 / size2).sqrt();
    println!(
        "tip y at the end: {tip_y:.4} m; secondary motion vs full space (same live poses): \
         relative error {rel:.3} over {steps} steps"
    );
    // 0.78 measured: 12 rig-orthogonal skinning modes hold this swing's secondary motion only
    // roughly (the accuracy of rigged subspaces is issue 14's open work); above 1 the reduced
    // run would be no closer to full space than no secondary motion at all.
    assert!(
        rel.is_finite() && rel < 1.0,
        "reduced run left the full-space run"
    );
    Ok(())
}
