//! Subspace mixed FEM: the stretch and its derivative against finite differences, the energy on
//! the stretch against the energy on F, and the mixed and standard steps with the full basis
//! and every tet a cubature point against the full-space implicit Euler step of the same energy.

mod common;

use nalgebra::Matrix3;
use romflex::fem::{ElementGeometry, EnergyModel, Lame, Material};
use romflex::sim::mixed::{Cubature, Formulation, MixedSim};
use romflex::sim::stretch::{Vec6, energy_on_stretch, from_six, stretch_and_jacobian, to_six};
use romflex::sim::{Drive, FullSpaceSim, Keyframe, SimConfig};
use romflex::subspace::DenseBasis;
use std::sync::Arc;

fn random_f(rng: &mut common::Rng, spread: f64) -> Matrix3<f64> {
    loop {
        let f = Matrix3::identity() + Matrix3::from_fn(|_, _| spread * rng.sym());
        if f.determinant() > 0.2 {
            return f;
        }
    }
}

#[test]
fn the_stretch_and_its_derivative_match_finite_differences() {
    let mut rng = common::Rng(3);
    for _ in 0..50 {
        // A stretch, then a large rotation: S must not see the rotation.
        let f = random_f(&mut rng, 0.4);
        let axis = nalgebra::Vector3::new(rng.sym(), rng.sym(), rng.sym()) * 2.0;
        let rot = nalgebra::Rotation3::new(axis).into_inner();
        let (s, jac) = stretch_and_jacobian(&(rot * f)).unwrap();
        let (s0, _) = stretch_and_jacobian(&f).unwrap();
        assert!((s - s0).amax() < 1e-12, "S is rotation invariant");
        // F = R S with R a rotation and S symmetric positive definite.
        let sm = from_six(&s);
        let r = rot * f * sm.try_inverse().unwrap();
        assert!((r.transpose() * r - Matrix3::identity()).amax() < 1e-10);
        assert!(sm.symmetric_eigenvalues().min() > 0.0);
        let fr = rot * f;
        for col in 0..9 {
            let mut d = Matrix3::zeros();
            d[(col % 3, col / 3)] = 1.0;
            let eps = 1e-6;
            let (sp, _) = stretch_and_jacobian(&(fr + d * eps)).unwrap();
            let (sm_, _) = stretch_and_jacobian(&(fr - d * eps)).unwrap();
            let fd = (sp - sm_) / (2.0 * eps);
            assert!(
                (fd - jac.column(col)).amax() < 1e-7,
                "{fd} vs {}",
                jac.column(col)
            );
        }
    }
}

#[test]
fn an_inverted_tet_has_the_signed_stretch_and_its_derivative() {
    // det F < 0: R stays a proper rotation and S carries the reflection (one negative
    // eigenvalue), the signed SVD's convention; the derivative still matches differences.
    let mut rng = common::Rng(11);
    for _ in 0..30 {
        let mut f = random_f(&mut rng, 0.3);
        f.column_mut(2).neg_mut();
        let (s, jac) = stretch_and_jacobian(&f).unwrap();
        let sm = from_six(&s);
        let ev = sm.symmetric_eigenvalues();
        assert_eq!(ev.iter().filter(|&&e| e < 0.0).count(), 1, "{ev}");
        let r = f * sm.try_inverse().unwrap();
        assert!((r.transpose() * r - Matrix3::identity()).amax() < 1e-10);
        assert!((r.determinant() - 1.0).abs() < 1e-10);
        for col in 0..9 {
            let mut d = Matrix3::zeros();
            d[(col % 3, col / 3)] = 1.0;
            let eps = 1e-6;
            let fd = (stretch_and_jacobian(&(f + d * eps)).unwrap().0
                - stretch_and_jacobian(&(f - d * eps)).unwrap().0)
                / (2.0 * eps);
            assert!(
                (fd - jac.column(col)).amax() < 1e-6,
                "{fd} vs {}",
                jac.column(col)
            );
        }
    }
}

#[test]
fn the_energy_on_the_stretch_matches_the_energy_on_f() {
    let mut rng = common::Rng(5);
    let l = Material {
        youngs: 1e5,
        poisson: 0.45,
        density: 1e3,
    }
    .lame();
    for model in [EnergyModel::Arap, EnergyModel::StableNeoHookean] {
        for trial in 0..40 {
            // Large stretches for the value and gradient; near rest (where Ψ is convex, so the
            // PSD projection changes nothing) for the Hessian.
            let near_rest = trial % 2 == 1;
            let f = random_f(&mut rng, if near_rest { 0.02 } else { 0.15 });
            let (s, _) = stretch_and_jacobian(&f).unwrap();
            let (psi, g, h) = energy_on_stretch(model, l, &s).unwrap();
            // Ψ(S(F)) = Ψ(F): isotropic energies see F only through its stretch.
            let psi_f = model.density(&f, l).unwrap();
            assert!(
                (psi - psi_f).abs() <= 1e-10 * psi_f.abs().max(1.0),
                "{psi} vs {psi_f}"
            );
            let e = |s: &Vec6| model.density(&from_six(s), l).unwrap();
            for i in 0..6 {
                let mut d = Vec6::zeros();
                d[i] = 1e-6;
                let fd = (e(&(s + d)) - e(&(s - d))) / 2e-6;
                assert!(
                    (fd - g[i]).abs() <= 1e-6 * g.amax().max(l.mu),
                    "{model:?} {i}"
                );
                if !near_rest {
                    continue;
                }
                let (_, gp, _) = energy_on_stretch(model, l, &(s + d)).unwrap();
                let (_, gm, _) = energy_on_stretch(model, l, &(s - d)).unwrap();
                let hd = (gp - gm) / 2e-6;
                assert!(
                    (hd - h.column(i)).amax() <= 1e-5 * h.amax(),
                    "{model:?} {i}: {hd} vs {}",
                    h.column(i)
                );
            }
            // Projected: positive semidefinite everywhere.
            let ev = h.symmetric_eigenvalues();
            assert!(ev.min() >= -1e-9 * ev.amax(), "{model:?}: {ev}");
        }
    }
    assert_eq!(
        to_six(&from_six(&Vec6::new(1., 2., 3., 4., 5., 6.))),
        Vec6::new(1., 2., 3., 4., 5., 6.)
    );
}

/// A small pinned bar, its full basis (every free DOF a column) and every tet a cubature point.
fn full_basis_problem(
    model: EnergyModel,
    e: f64,
) -> (romflex::mesh::TetMesh, Vec<bool>, Vec<Lame>, Vec<f64>) {
    let mesh = romflex::mesh::generate::box_mesh([1.0, 0.25, 0.25], [4, 1, 1]).unwrap();
    let pinned: Vec<bool> = mesh.vertices.iter().map(|p| p[0] == 0.0).collect();
    let mat = Material {
        youngs: e,
        poisson: if model == EnergyModel::Arap {
            0.0
        } else {
            0.49
        },
        density: 1000.0,
    };
    let lame = vec![mat.lame(); mesh.num_tets()];
    let density = vec![mat.density; mesh.num_tets()];
    (mesh, pinned, lame, density)
}

fn mixed_sim(
    mesh: &romflex::mesh::TetMesh,
    pinned: &[bool],
    lame: &[Lame],
    density: &[f64],
    model: EnergyModel,
    formulation: Formulation,
    config: SimConfig,
) -> MixedSim {
    let n = mesh.num_vertices();
    let free: Vec<usize> = (0..3 * n).filter(|&i| !pinned[i / 3]).collect();
    let columns = faer::Mat::from_fn(
        3 * n,
        free.len(),
        |i, j| if free[j] == i { 1.0 } else { 0.0 },
    );
    let basis = Arc::new(DenseBasis { columns });
    let geom = ElementGeometry::new(mesh).unwrap();
    let per_tet = romflex::cubature::Clusters::per_tet(mesh.num_tets());
    let avg = per_tet.averaging_operator(&geom.volume).unwrap();
    let cub = Cubature::new(mesh, &geom, basis.as_ref(), &avg, lame).unwrap();
    MixedSim::new(
        mesh,
        model,
        density,
        basis,
        cub,
        None,
        Some(pinned),
        formulation,
        config,
    )
    .unwrap()
}

#[test]
fn with_the_full_basis_both_steps_are_full_space_implicit_euler() {
    for model in [EnergyModel::Arap, EnergyModel::StableNeoHookean] {
        let (mesh, pinned, lame, density) = full_basis_problem(model, 1e5);
        let config = SimConfig {
            dt: 0.02,
            gravity: [0.0, 0.0, -9.81],
            newton_tol: 1e-10,
            max_newton_iters: 200,
            ..SimConfig::default()
        };
        let mut full =
            FullSpaceSim::new(&mesh, model, lame.clone(), &density, &pinned, None, config).unwrap();
        let mut sims = [Formulation::Mixed, Formulation::Standard]
            .map(|f| mixed_sim(&mesh, &pinned, &lame, &density, model, f, config));
        for step in 0..15 {
            assert!(full.step().unwrap().converged);
            let x = &full.x;
            let scale = full
                .displacement()
                .iter()
                .fold(0.0f64, |a, b| a.max(b.abs()));
            for sim in sims.iter_mut() {
                let st = sim.step().unwrap();
                assert!(
                    st.converged,
                    "{model:?} {:?} step {step}: {st:?}",
                    sim.formulation
                );
                let diff = sim
                    .positions()
                    .iter()
                    .zip(x)
                    .fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
                assert!(
                    diff <= 1e-6 * scale,
                    "{model:?} {:?} step {step}: {diff} of {scale}",
                    sim.formulation
                );
                assert!(st.constraint_residual <= 1e-7, "{st:?}");
            }
        }
    }
}

#[test]
fn a_drive_pulls_then_releases_the_same_in_full_space_and_in_the_full_basis() {
    // The free end of the bar is pulled sideways over 8 steps and released: the mixed and
    // standard steps (full basis, every tet a point) follow the full-space run with the same
    // springs, the driven vertices reach their target to the springs' give, and after the
    // release they leave it.
    let model = EnergyModel::Arap;
    let (mesh, pinned, lame, density) = full_basis_problem(model, 1e5);
    let config = SimConfig {
        dt: 0.02,
        gravity: [0.0, 0.0, 0.0],
        newton_tol: 1e-10,
        max_newton_iters: 200,
        ..SimConfig::default()
    };
    let end: Vec<usize> = (0..mesh.num_vertices())
        .filter(|&v| mesh.vertices[v][0] == 1.0)
        .collect();
    let pull = [0.0, 0.2, 0.0];
    let drive = Drive::new(
        "drive[0]",
        end.clone(),
        vec![
            Keyframe {
                time: 0.0,
                displacement: [0.0; 3],
            },
            Keyframe {
                time: 0.16,
                displacement: pull,
            },
        ],
        None,
        1e8,
    )
    .unwrap();
    let mut full =
        FullSpaceSim::new(&mesh, model, lame.clone(), &density, &pinned, None, config).unwrap();
    full.set_drives(vec![drive.clone()]).unwrap();
    let mut sims = [Formulation::Mixed, Formulation::Standard]
        .map(|f| mixed_sim(&mesh, &pinned, &lame, &density, model, f, config));
    for sim in sims.iter_mut() {
        sim.set_drives(vec![drive.clone()]).unwrap();
    }
    let gap = |x: &[f64]| {
        end.iter()
            .map(|&v| (x[3 * v + 1] - mesh.vertices[v][1] - pull[1]).abs())
            .fold(0.0f64, f64::max)
    };
    for step in 0..16 {
        assert!(full.step().unwrap().converged, "step {step}");
        for sim in sims.iter_mut() {
            assert!(sim.step().unwrap().converged);
            let diff = sim
                .positions()
                .iter()
                .zip(&full.x)
                .fold(0.0f64, |a, (p, q)| a.max((p - q).abs()));
            assert!(
                diff <= 1e-6 * 0.2,
                "{:?} step {step}: {diff}",
                sim.formulation
            );
        }
        if step == 7 {
            // At the end of the pull the springs (k = 1e8) hold the end to a micrometre.
            assert!(gap(&full.x) < 1e-5, "{}", gap(&full.x));
        }
    }
    // Released: the bar springs back toward rest, far from the pulled position.
    assert!(gap(&full.x) > 0.05, "{}", gap(&full.x));
}

#[test]
fn a_drive_interpolates_its_keyframes_and_rejects_bad_schedules() {
    let key = |time, y| Keyframe {
        time,
        displacement: [0.0, y, 0.0],
    };
    let d = Drive::new(
        "drive[0]",
        vec![0],
        vec![key(0.0, 0.0), key(1.0, 2.0)],
        Some(1.5),
        1.0,
    )
    .unwrap();
    assert_eq!(d.offset_at(0.25, 0.01), Some([0.0, 0.5, 0.0]));
    assert_eq!(
        d.offset_at(1.2, 0.01),
        Some([0.0, 2.0, 0.0]),
        "held until the release"
    );
    assert_eq!(d.offset_at(1.5, 0.01), Some([0.0, 2.0, 0.0]));
    assert_eq!(d.offset_at(1.51, 0.01), None, "released");
    let err = |r: romflex::Result<Drive>| r.unwrap_err().to_string();
    assert!(
        err(Drive::new(
            "drive[0]",
            vec![0],
            vec![key(1.0, 0.0), key(1.0, 1.0)],
            None,
            1.0
        ))
        .contains("drive[0].keyframes")
    );
    assert!(
        err(Drive::new(
            "drive[0]",
            vec![0],
            vec![key(0.0, 0.0)],
            Some(-1.0),
            1.0
        ))
        .contains("drive[0].release")
    );
    assert!(
        err(Drive::new(
            "drive[0]",
            vec![0],
            vec![key(0.0, 0.0)],
            None,
            0.0
        ))
        .contains("drive[0].stiffness")
    );
    assert!(
        err(Drive::new(
            "drive[0]",
            vec![0],
            vec![key(0.0, f64::NAN)],
            None,
            1.0
        ))
        .contains("drive[0].keyframes")
    );
    assert!(
        err(Drive::new(
            "drive[0]",
            vec![],
            vec![key(0.0, 0.0)],
            None,
            1.0
        ))
        .contains("drive[0].select")
    );
}

/// A small heterogeneous pendulum: a bar whose first fifth is 1e4 times stiffer, hanging from
/// one vertex at the stiff end, released at 45° from rest, gravity −y.
fn pendulum(integrator: &str, pins: &str, extra: &str) -> String {
    format!(
        r#"
[mesh]
box = {{ size = [1.0, 0.1, 0.14], cells = [10, 2, 2] }}
[material]
model = "arap"
youngs = 1e5
poisson = 0.0
density = 1000.0
[[material.region]]
box = {{ min = [-1.0, -1.0, -1.0], max = [0.2, 1.0, 1.0] }}
youngs = 1e9
[[pin]]
center = [0.0, 0.05, 0.07]
radius = 1e-6
[solve]
integrator = "{integrator}"
dt = 0.01
steps = 120
gravity = [6.9367, -6.9367, 0.0]
max_iters = 20
tol = 1e-8
[subspace]
kind = "skinning"
modes = 6
clusters = 40
pins = "{pins}"
{extra}
"#
    )
}

/// With the pin built into the modes the stiff part's weights are nearly zero, so it cannot
/// turn and the bar hangs bent at the stiff-soft joint; with the pin as a constraint on the
/// free body's modes the whole bar swings about the pin, as in full space. The section is not
/// square, so no eigenvalue is double and the 6 modes are one well-defined subspace (a square
/// one made the result depend on roundoff, debug against release). Measured (120 steps, 6
/// modes, 40 clusters: 32 soft, 8 stiff, as the volumes split them): the second amplitude
/// 40.3° in both mixed and standard reduced FEM against 40.4° in full space; the stiff part's
/// largest rotation 80.5° against 82.8°; trajectory error 0.022; with built-in pins the stiff
/// part turns 0.0°. At 20 clusters the error depends on the k-means seed (0.04 to 0.28 over
/// seven seeds, with and without clusters kept within a stiffness band): too few to test with.
#[test]
fn a_stiff_part_at_a_single_pin_turns_with_constrained_pins() {
    let load =
        |t: &str| romflex::scene::Scene::from_str(t, std::path::Path::new("p.toml")).unwrap();
    use romflex::scene::Integrator::{Full, Mfem, ReducedFem};
    let free = romflex::swing::swing(
        &load(&pendulum("mfem", "constraint", "")),
        &[Full, Mfem, ReducedFem],
        120,
    )
    .unwrap();
    let built_in =
        romflex::swing::swing(&load(&pendulum("mfem", "basis", "")), &[Mfem], 120).unwrap();
    let full = &free.runs[0];
    assert_eq!(full.amplitudes_deg.len(), 2, "{full:?}");
    for r in &free.runs[1..] {
        assert_eq!(r.unconverged_steps, 0);
        assert_eq!(r.amplitudes_deg.len(), 2, "{r:?}");
        assert!(
            (r.amplitudes_deg[1] / full.amplitudes_deg[1] - 1.0).abs() < 0.03,
            "{r:?}"
        );
        let ratio = r.stiff_rotation_deg / full.stiff_rotation_deg;
        assert!((0.85..1.15).contains(&ratio), "{r:?}");
        assert!(r.trajectory_error.unwrap() < 0.1, "{r:?}");
    }
    assert!(
        built_in.runs[0].stiff_rotation_deg < 1.0,
        "{:?}",
        built_in.runs[0]
    );
}

#[test]
fn bad_mixed_scenes_are_errors_naming_the_key() {
    let parse = |t: &str| {
        romflex::scene::Scene::from_str(t, std::path::Path::new("p.toml"))
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    let ok = pendulum("mfem", "constraint", "");
    // A ball that selects nothing, and one with a bad radius.
    let nothing = ok.replace("center = [0.0, 0.05, 0.07]", "center = [5.0, 5.0, 5.0]");
    let scene = romflex::scene::Scene::from_str(&nothing, std::path::Path::new("p.toml")).unwrap();
    let e = romflex::scene::prepare(&scene)
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("pin[0] selects no vertex"), "{e}");
    assert!(parse(&ok.replace("radius = 1e-6", "radius = -1.0")).contains("pin[0].radius"));
    assert!(parse(&ok.replace("radius = 1e-6", "radius = 1e-6\naxis = \"x\"")).contains("pin[0]"));
    // Impossible materials and the options the integrator does not read.
    assert!(parse(&ok.replace("youngs = 1e9", "youngs = -1e9")).contains("youngs"));
    assert!(parse(&ok.replace("youngs = 1e9", "youngs = nan")).contains("youngs"));
    assert!(parse(&ok.replace("density = 1000.0", "density = nan")).contains("density"));
    assert!(parse(&ok.replace("poisson = 0.0", "poisson = 0.5")).contains("poisson"));
    assert!(
        parse(&ok.replace("model = \"arap\"", "model = \"linear\"")).contains("material.model")
    );
    assert!(
        parse(&pendulum("reduced", "basis", "cubature = \"averaged\""))
            .contains("subspace.cubature")
    );
    assert!(parse(&ok.replace("kind = \"skinning\"", "kind = \"pod\"")).contains("subspace.kind"));
    assert!(
        parse(&pendulum("mfem", "constraint", "drive_response = true"))
            .contains("subspace.drive_response")
    );
    // Pins as constraints: one mode (the constant weight: affine maps) held at the eight
    // vertices of a slab leaves no direction.
    let face = pendulum("mfem", "constraint", "")
        .replace(
            "center = [0.0, 0.05, 0.07]\nradius = 1e-6",
            "axis = \"x\"\nbelow = 0.1",
        )
        .replace("modes = 6", "modes = 1");
    let scene = romflex::scene::Scene::from_str(&face, std::path::Path::new("p.toml")).unwrap();
    let body = romflex::scene::prepare(&scene).unwrap();
    let e = romflex::run::build_simulator(&scene, &body)
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("subspace.pins"), "{e}");
    // Drives: one on a pinned vertex, one that selects nothing, bad keys, and the local-global
    // integrator, which has no drives.
    let prepare_err = |t: &str| {
        let scene = romflex::scene::Scene::from_str(t, std::path::Path::new("p.toml")).unwrap();
        match romflex::scene::prepare(&scene) {
            Err(e) => e.to_string(),
            Ok(body) => romflex::run::build_simulator(&scene, &body)
                .map(|_| ())
                .unwrap_err()
                .to_string(),
        }
    };
    let drive = |select: &str, rest: &str| {
        format!(
            "{ok}\n[[drive]]\nselect = {{ {select} }}\nkeyframes = [{{ time = 0.0, displacement = [0.0, 0.0, 0.1] }}]\n{rest}"
        )
    };
    let e = prepare_err(&drive("center = [0.0, 0.05, 0.07], radius = 1e-6", ""));
    assert!(e.contains("drive[0] selects 1 pinned vertices"), "{e}");
    let e = prepare_err(&drive("axis = \"x\", above = 9.0", ""));
    assert!(e.contains("drive[0] selects no vertex"), "{e}");
    assert!(
        parse(&drive("axis = \"x\", above = 0.9", "stiffness = -1.0"))
            .contains("drive[0].stiffness")
    );
    assert!(
        parse(&drive("axis = \"x\", above = 0.9", "release = nan")).contains("drive[0].release")
    );
    assert!(parse(&drive("radius = 0.1", "")).contains("drive[0].select"));
    let local_global = drive("axis = \"x\", above = 0.9", "")
        .replace("integrator = \"mfem\"", "integrator = \"reduced\"");
    let e = prepare_err(&local_global.replace("pins = \"constraint\"", "pins = \"basis\""));
    assert!(e.contains("drive"), "{e}");
}

/// The pendulum bar with a stiff part of Young's modulus `stiff` (the soft part's is 1e5) at
/// h = 1/24 s and 2 SQP (mixed) or Newton (standard) iterations a step.
fn stiff_pendulum(stiff: &str) -> romflex::scene::Scene {
    let text = pendulum("mfem", "constraint", "")
        .replace("youngs = 1e9", &format!("youngs = {stiff}"))
        .replace("dt = 0.01", "dt = 0.041666666666666664")
        .replace("max_iters = 20", "max_iters = 2");
    romflex::scene::Scene::from_str(&text, std::path::Path::new("p.toml")).unwrap()
}

/// Stress: the pendulum bar with stiffness contrasts of 1e8 and 1e12 (E = 1e5 against 1e13
/// and 1e17) at h = 1/24 s, 2,000 steps of 2 iterations: every state stays finite and the
/// energy (KE + gravitational PE; implicit Euler dissipates it) never rises above its start
/// (measured: at most −0.011 of m g ℓ after the first step; −0.24 to −0.33 at the end). Before
/// the steps started from z_n instead of the inertial predictor, both integrators diverged at
/// 1e12 after ~100 steps.
#[test]
fn contrasts_of_1e8_and_1e12_at_large_steps_stay_finite_and_energy_bounded() {
    for stiff in ["1e13", "1e17"] {
        let report = romflex::swing::swing(
            &stiff_pendulum(stiff),
            &[
                romflex::scene::Integrator::Mfem,
                romflex::scene::Integrator::ReducedFem,
            ],
            2000,
        )
        .unwrap();
        for r in &report.runs {
            let name = format!("E = {stiff}, {:?}", r.integrator);
            assert!(r.angle_deg.iter().all(|a| a.is_finite()), "{name}");
            assert!(r.max_energy_rise <= 0.0, "{name}: {}", r.max_energy_rise);
            assert!(r.energy_change < -0.2, "{name}: {}", r.energy_change);
        }
    }
}

/// At a contrast of 1e12 (E = 1e5 / 1e17, h = 1/24 s, 2 iterations, 200 steps) the mixed step
/// follows full space and lets the stiff part turn, where standard reduced FEM in the same
/// subspace and cubature locks it (the paper's claim), with either system matrix. Measured:
/// trajectory error 0.040 (mfem, its default incremental system; 0.038 with the exact one)
/// against 0.525 (reduced-fem); the stiff part's largest rotation 71.1° (71.0° exact), 1.3°
/// (reduced-fem), 73.9° (full space); second amplitude 30.8° (both systems) against full
/// space's 31.5°. With the incremental system on the stiff points too (not the default) the
/// error was 0.54: the swing froze after two half-swings.
#[test]
fn at_a_contrast_of_1e12_the_mixed_step_follows_full_space_and_standard_fem_locks() {
    use romflex::scene::Integrator::{Full, Mfem, ReducedFem};
    let scene = stiff_pendulum("1e17");
    let report = romflex::swing::swing(&scene, &[Full, Mfem, ReducedFem], 200).unwrap();
    let [full, mfem, standard] = &report.runs[..] else {
        panic!("three runs")
    };
    let mut exact_scene = scene.clone();
    exact_scene.spec.solve.mfem_hessian = romflex::sim::mixed::MixedHessian::Exact;
    let exact = romflex::swing::swing(&exact_scene, &[Full, Mfem], 200).unwrap();
    assert_eq!(full.unconverged_steps, 0);
    let error = |r: &romflex::swing::SwingRun| r.trajectory_error.unwrap();
    for (name, run) in [("mfem", mfem), ("mfem, exact system", &exact.runs[1])] {
        assert!(error(run) < 0.15, "{name}: {}", error(run));
        assert!(
            (run.stiff_rotation_deg / full.stiff_rotation_deg - 1.0).abs() < 0.1,
            "{name}: {} vs {}",
            run.stiff_rotation_deg,
            full.stiff_rotation_deg
        );
        assert!((run.amplitudes_deg[1] / full.amplitudes_deg[1] - 1.0).abs() < 0.05);
    }
    assert!(error(standard) > 0.35, "reduced-fem: {}", error(standard));
    assert!(
        standard.stiff_rotation_deg < 5.0,
        "{}",
        standard.stiff_rotation_deg
    );
}

/// One SQP iteration a step, the low-iteration regime the paper argues for (the pendulum bar,
/// contrast 1e4, h = 0.01 s, 400 steps): the mixed step keeps the swing and angular momentum
/// that standard reduced FEM in the same subspace loses, and is nearer full space. Measured:
/// amplitudes 44.1 → 43.2° (mfem; 43.1° with the exact system) and 28.3 → 15.4° (reduced-fem)
/// from the 2nd to the 5th half-swing, full space 40.4 → 31.1°; peak |L| 14.30 (14.28 exact)
/// against 11.97; trajectory errors 0.147 (0.146 exact) against 0.226; no run's energy rises
/// above its start.
#[test]
fn with_one_iteration_a_step_the_mixed_step_keeps_the_swing_standard_fem_loses() {
    use romflex::scene::Integrator::{Full, Mfem, ReducedFem};
    let text = pendulum("mfem", "constraint", "").replace("max_iters = 20", "max_iters = 1");
    let scene = romflex::scene::Scene::from_str(&text, std::path::Path::new("p.toml")).unwrap();
    let report = romflex::swing::swing(&scene, &[Full, Mfem, ReducedFem], 400).unwrap();
    let [full, mfem, standard] = &report.runs[..] else {
        panic!("three runs")
    };
    assert_eq!(full.unconverged_steps, 0);
    for r in &report.runs {
        assert!(
            r.amplitudes_deg.len() >= 5,
            "{:?}: {:?}",
            r.integrator,
            r.amplitudes_deg
        );
        assert!(
            r.max_energy_rise <= 0.0,
            "{:?}: {}",
            r.integrator,
            r.max_energy_rise
        );
    }
    let (a, b) = (&mfem.amplitudes_deg, &standard.amplitudes_deg);
    assert!(a[4] > 0.9 * a[1], "mfem keeps its swing: {a:?}");
    assert!(
        b[4] < 0.6 * a[4],
        "reduced-fem loses it: {b:?} against {a:?}"
    );
    assert!(
        mfem.peak_angular_momentum > 1.1 * standard.peak_angular_momentum,
        "{} vs {}",
        mfem.peak_angular_momentum,
        standard.peak_angular_momentum
    );
    let error = |r: &romflex::swing::SwingRun| r.trajectory_error.unwrap();
    assert!(error(mfem) < 0.25, "mfem: {}", error(mfem));
    assert!(
        error(mfem) < error(standard),
        "{} vs {}",
        error(mfem),
        error(standard)
    );
}

/// A bar clamped at x = 0 whose free end is pulled sideways over 0.2 s and released (a small
/// slingshot), in 4 skinning modes against full space: with the drive's static response in the
/// basis (the default) the trajectory error is lower than with the modes alone (measured 0.090
/// against 0.123; on the pegasus slingshot 0.66 against 0.91, measured before the steps
/// started from z_n).
#[test]
fn the_drive_response_makes_a_pulled_bar_follow_full_space() {
    let scene = |response: bool| {
        let text = format!(
            r#"
[mesh]
box = {{ size = [1.0, 0.1, 0.14], cells = [10, 2, 2] }}
[material]
model = "arap"
youngs = 1e5
poisson = 0.0
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[[drive]]
select = {{ axis = "x", above = 1.0 }}
keyframes = [{{ time = 0.0, displacement = [0.0, 0.0, 0.0] }}, {{ time = 0.2, displacement = [0.0, 0.3, 0.0] }}]
stiffness = 1e6
[solve]
integrator = "mfem"
dt = 0.01
steps = 50
gravity = [0.0, -1.0, 0.0]
max_iters = 20
tol = 1e-8
[subspace]
kind = "skinning"
modes = 4
clusters = 40
drive_response = {response}
"#
        );
        romflex::scene::Scene::from_str(&text, std::path::Path::new("p.toml")).unwrap()
    };
    let error = |response: bool| {
        let report = romflex::swing::swing(
            &scene(response),
            &[
                romflex::scene::Integrator::Mfem,
                romflex::scene::Integrator::Full,
            ],
            50,
        )
        .unwrap();
        (report.runs[0].trajectory_error.unwrap(), report.runs[0].dim)
    };
    let (with, dim_with) = error(true);
    let (without, dim_without) = error(false);
    assert_eq!(dim_with, dim_without + 3, "three response directions");
    assert!(with < 0.85 * without, "with {with}, without {without}");
}

/// The pegasus drop's cubature samples its stiff horn (label 1, E = 1e9 against 1e6; 1,177 of
/// 58,401 tets, 0.24 % of the volume). Before clusters were kept within a stiffness band, k-means
/// on the 12 skinning modes mixed the horn into soft clusters and none of the 306 representative
/// tets was a horn tet, so the horn's stiffness reached the run only through the subspace.
#[test]
fn the_pegasus_drop_samples_its_stiff_horn() {
    if common::shared_data("pegasus/pegasus.mesh").is_none() {
        return;
    }
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/pegasus_drop.toml");
    let scene = romflex::scene::Scene::load(&path).unwrap();
    let body = romflex::scene::prepare(&scene).unwrap();
    let sub = body
        .eigenmodes_with(
            romflex::subspace::ModeKind::Skinning,
            12,
            romflex::fem::MassKind::Lumped,
            None,
            romflex::body::PinHandling::Constraint,
        )
        .unwrap();
    let clusters = body.clusters(&sub, 300, 0).unwrap();
    let geom = ElementGeometry::new(&body.mesh).unwrap();
    let features = romflex::cubature::tet_features(&body.mesh, &sub.features, sub.feature_dim);
    let points = clusters
        .representatives(&features, sub.feature_dim, &geom.volume)
        .unwrap();
    let youngs = body.materials.youngs();
    let horn: Vec<usize> = (0..points.num_clusters())
        .filter(|&c| youngs[points.tets[c] as usize] == 1e9)
        .collect();
    assert!(!horn.is_empty(), "no cubature tet in the horn");
    // The horn's points carry the horn's volume, no more and no less.
    let horn_volume: f64 = (0..body.mesh.num_tets())
        .filter(|&t| youngs[t] == 1e9)
        .map(|t| geom.volume[t])
        .sum();
    let carried: f64 = horn.iter().map(|&c| points.totals[c]).sum();
    assert!(
        (carried / horn_volume - 1.0).abs() < 1e-12,
        "{carried} vs {horn_volume}"
    );
}
