#![allow(dead_code)]
//! Helpers shared by the integration tests.

use std::path::{Path, PathBuf};

/// Parses scene text (named `test.toml` in messages) and prepares it.
pub fn load(text: &str) -> (romflex::scene::Scene, romflex::body::Body) {
    let scene = romflex::scene::Scene::from_str(text, Path::new("test.toml")).unwrap();
    let prep = romflex::scene::prepare(&scene).unwrap();
    (scene, prep)
}

/// Set (to anything but `0`) where `../shared/data` must be present, as in CI (`.ci/run`): a
/// test that needs it then fails instead of skipping, so a missing data set cannot pass
/// silently.
pub const REQUIRE_SHARED_DATA: &str = "ROMFLEX_REQUIRE_SHARED_DATA";

/// `../shared/data/<rel>` if present; tests that need it print a skip note otherwise, or fail
/// when [`REQUIRE_SHARED_DATA`] is set.
pub fn shared_data(rel: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(rel);
    if p.exists() {
        return Some(p);
    }
    let required = std::env::var(REQUIRE_SHARED_DATA).is_ok_and(|v| v != "0");
    assert!(
        !required,
        "{} not present, and {REQUIRE_SHARED_DATA} says it must be",
        p.display()
    );
    eprintln!("SKIP: {} not present", p.display());
    None
}

/// The crate's deterministic SplitMix64 with the state as a plain seed, so tests are
/// reproducible and need no extra crates.
pub struct Rng(pub u64);
impl Rng {
    /// Uniform in [-1, 1).
    pub fn sym(&mut self) -> f64 {
        let mut g = romflex::rng::SplitMix64(self.0);
        let x = g.next_f64();
        self.0 = g.0;
        2.0 * x - 1.0
    }
}

pub fn rotation(axis: [f64; 3], angle: f64) -> nalgebra::Matrix3<f64> {
    *nalgebra::Rotation3::from_axis_angle(
        &nalgebra::Unit::new_normalize(nalgebra::Vector3::from(axis)),
        angle,
    )
    .matrix()
}

/// Runs the `romflex` binary in `cwd`: (exit code, stdout, stderr).
pub fn romflex(args: &[&str], cwd: &Path) -> (i32, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_romflex"))
        .args(args)
        .current_dir(cwd)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

/// Runs the Khronos validator on `files` where it is installed (`.ci-node`, as `.ci/run`
/// installs it); required where ROMFLEX_REQUIRE_SHARED_DATA is set, as in CI.
pub fn validate_gltf(files: &[&Path]) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let modules = root.join(".ci-node/node_modules");
    if !modules.join("gltf-validator").exists() {
        let required = std::env::var(REQUIRE_SHARED_DATA).is_ok_and(|v| v != "0");
        assert!(
            !required,
            "gltf-validator is not installed in {}",
            modules.display()
        );
        eprintln!(
            "SKIP: gltf-validator not installed in {}",
            modules.display()
        );
        return;
    }
    let out = std::process::Command::new("node")
        .arg(root.join("scripts/validate_gltf.js"))
        .args(files)
        .env("NODE_PATH", &modules)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for line in text.lines() {
        let r: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(r["errors"], 0, "{line}");
        assert_eq!(r["warnings"], 0, "{line}");
    }
}

/// A small walking quadruped (data/locomotion_quadruped.toml, coarser: 12 × 6 × 5 cells, 8
/// modes, 30 clusters, 4 actuated modes, 40 contact points, 150 steps); `extra` is appended
/// after `[gait]`.
pub fn quadruped_scene(friction: f64, extra: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [0.8, 0.4, 0.3], cells = [12, 6, 5] }}
carve = [
  {{ min = [0.15, -1.0, -1.0], max = [0.65, 2.0, 0.1] }},
  {{ min = [-1.0, 0.1, -1.0], max = [2.0, 0.3, 0.1] }},
]
[material]
model = "arap"
youngs = 1e5
poisson = 0.3
density = 1000.0
[solve]
integrator = "reduced"
dt = 0.01
steps = 150
gravity = [0.0, 0.0, -9.81]
max_iters = 10
tol = 1e-4
[subspace]
kind = "skinning"
modes = 8
clusters = 30
[actuation]
modes = [0, 1, 2, 3]
[contact]
friction = {friction}
points = 40
[gait]
direction = [1.0, 0.0, 0.0]
{extra}
"#
    )
}

/// `romflex bench`'s sweep of a shipped CROM model beside one other kind, r = 4 on 50 sample
/// clusters, with the error budget: CROM's run is `runs[0]`, the other's `runs[1]`.
pub fn crom_beside(
    scene: &Path,
    crom_model: &Path,
    other: romflex::scene::SubspaceKind,
) -> romflex::bench::SweepReport {
    let scene = romflex::scene::Scene::load(scene).unwrap();
    romflex::bench::sweep(
        &scene,
        &[romflex::scene::SubspaceKind::Crom, other],
        &[4],
        &[50],
        &romflex::bench::SweepOptions {
            reference: None,
            budget: true,
            crom_model: Some(crom_model),
            ..Default::default()
        },
        |_| {},
    )
    .unwrap()
}

/// The latent simulator of `decoder` on `body` with every tet sampled (exact integration).
pub fn every_tet_latent_sim(
    body: &romflex::body::Body,
    decoder: std::sync::Arc<dyn romflex::crom::LatentDecoder>,
    config: romflex::sim::SimConfig,
) -> romflex::crom::LatentSim {
    let geom = romflex::fem::ElementGeometry::new(&body.mesh).unwrap();
    romflex::crom::LatentSim::new(
        &body.mesh,
        &geom,
        &body.materials.lame(),
        &body.materials.density(),
        body.energy,
        Some(&body.loads),
        decoder,
        &romflex::crom::LatentCubature::every_tet(body.mesh.num_tets()),
        config,
    )
    .unwrap()
}

/// Dense layers of `sizes` with weights ~ 1.5/√fan-in and biases ~ 0.3, uniform (decoders for
/// tests that need no training).
pub fn random_layers(sizes: &[usize], rng: &mut Rng) -> Vec<romflex_training::DenseLayer> {
    sizes
        .windows(2)
        .map(|io| romflex_training::DenseLayer {
            inputs: io[0],
            outputs: io[1],
            weight: (0..io[0] * io[1])
                .map(|_| (1.5 * rng.sym() / (io[0] as f64).sqrt()) as f32)
                .collect(),
            bias: (0..io[1]).map(|_| (0.3 * rng.sym()) as f32).collect(),
        })
        .collect()
}
