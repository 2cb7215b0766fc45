//! The `romflex` binary end to end: JSON reports, frame output, demo, convert.

mod common;
use common::romflex;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("romflex-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn inspect_json_reports_counts_volume_boundary_components() {
    let dir = tmp("inspect");
    let mesh = romflex::mesh::generate::box_mesh([2.0, 1.0, 1.0], [4, 2, 2]).unwrap();
    std::fs::write(
        dir.join("b.mesh"),
        romflex::mesh::io::medit::write(&mesh, None),
    )
    .unwrap();
    let (code, out, err) = romflex(&["inspect", "b.mesh", "--json"], &dir);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON object");
    assert_eq!(v["vertices"], 45);
    assert_eq!(v["tets"], 96);
    assert!((v["volume"].as_f64().unwrap() - 2.0).abs() < 1e-12);
    assert_eq!(v["boundary_faces"], 4 * (4 * 2 + 4 * 2 + 2 * 2));
    assert_eq!(v["components"], 1);
    if let Some(fish) = common::shared_data("cd_fish/cd_fish.msh") {
        let (code, out, _) = romflex(&["inspect", fish.to_str().unwrap(), "--json"], &dir);
        assert_eq!(code, 0);
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(
            (v["vertices"].as_u64(), v["tets"].as_u64()),
            (Some(10000), Some(42205))
        );
    }
}

#[test]
fn simulate_json_writes_frames_and_reports_timings() {
    let dir = tmp("simulate");
    std::fs::write(
        dir.join("s.toml"),
        r#"
[mesh]
box = { size = [1.0, 0.1, 0.1], cells = [8, 1, 1] }
[material]
model = "corotational"
youngs = 1e5
poisson = 0.3
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
steps = 6
[output]
dir = "frames"
formats = ["vtu", "obj", "mesh"]
every = 2
"#,
    )
    .unwrap();
    let (code, out, err) = romflex(&["simulate", "s.toml", "--json"], &dir);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.is_empty(),
        "no progress bar or warnings in --json mode: {err}"
    );
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["steps"], 6);
    let sec = |k: &str| v["seconds"][k].as_f64().unwrap();
    // At least half of the 6 steps took the median time or longer, and they are inside total.
    assert!(
        sec("precompute") > 0.0
            && sec("per_step_median") > 0.0
            && sec("total") >= sec("precompute") + 3.0 * sec("per_step_median"),
        "{}",
        v["seconds"]
    );
    assert_eq!(v["output_dir"], "frames");
    let frames = dir.join("frames");
    // Frames 0, 2, 4, 6.
    for k in 0..4 {
        assert!(frames.join(format!("frame_{k:05}.vtu")).exists());
        assert!(frames.join(format!("surface_{k:05}.obj")).exists());
        assert!(frames.join(format!("frame_{k:05}.mesh")).exists());
    }
    assert!(!frames.join("frame_00004.vtu").exists());
    let pvd = std::fs::read_to_string(frames.join("frames.pvd")).unwrap();
    assert_eq!(pvd.matches("<DataSet").count(), 4);
    // The last MEDIT frame is a valid, sagged mesh.
    let last = romflex::mesh::io::read_mesh(&frames.join("frame_00003.mesh"))
        .unwrap()
        .mesh;
    let tip_z = last
        .vertices
        .iter()
        .filter(|p| p[0] > 0.99)
        .map(|p| p[2])
        .fold(f64::INFINITY, f64::min);
    assert!(tip_z < 0.0, "the beam should sag under gravity");
}

#[test]
fn beam_demo_writes_frames_and_a_png_plot() {
    let dir = tmp("demo");
    let (code, out, err) = romflex(&["demo", "--beam", "--out", "d", "--json"], &dir);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["steps"], 200);
    let png = std::fs::read(dir.join("d/tip_deflection.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(dir.join("d/frames.pvd").exists());
    let csv = std::fs::read_to_string(dir.join("d/tip_deflection.csv")).unwrap();
    assert_eq!(csv.lines().count(), 202);
    // The tip swings below its rest position and comes back part of the way (damped oscillation).
    let z: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    let (imin, zmin) =
        z.iter().enumerate().fold(
            (0, f64::INFINITY),
            |a, (i, &v)| if v < a.1 { (i, v) } else { a },
        );
    assert!(zmin < -0.05 && imin < 100);
    assert!(z[imin..].iter().copied().fold(f64::NEG_INFINITY, f64::max) > zmin / 2.0);
    // Implicit Euler only dissipates: the energy falls every step (measured by at least
    // 5e-3 J a step), from rest to below zero (gravity's work exceeds the stored strain).
    let e: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap().parse().unwrap())
        .collect();
    assert!(e[0].abs() < 1e-9 && e[e.len() - 1] < -1.0, "{e:?}");
    assert!(e.windows(2).all(|w| w[1] < w[0]), "{e:?}");
    assert!(dir.join("d/energy.png").exists());
}

#[test]
fn convert_writes_every_format() {
    let dir = tmp("convert");
    let mesh = romflex::mesh::generate::cylinder_mesh(0.5, 2.0, [4, 2]).unwrap();
    std::fs::write(
        dir.join("c.msh"),
        romflex::mesh::io::gmsh::write_v22_binary(&mesh),
    )
    .unwrap();
    for out in ["c.mesh", "c2.msh", "c.node", "c.vtu", "c.obj"] {
        let (code, _, err) = romflex(&["convert", "c.msh", out], &dir);
        assert_eq!(code, 0, "{out}: {err}");
    }
    for f in ["c.mesh", "c2.msh", "c.ele"] {
        let back = romflex::mesh::io::read_mesh(&dir.join(f)).unwrap().mesh;
        assert_eq!(back, mesh, "{f}");
    }
}

#[cfg(feature = "hdf5")]
#[test]
fn hdf5_trajectory_round_trips_bit_exactly() {
    let dir = tmp("h5");
    std::fs::write(
        dir.join("s.toml"),
        "[mesh]\nbox = { size = [1.0, 0.1, 0.1], cells = [4, 1, 1] }\n[material]\nmodel = \"linear\"\nyoungs = 1e5\npoisson = 0.3\ndensity = 1000.0\n[[pin]]\naxis = \"x\"\nbelow = 0.0\n[solve]\nsteps = 3\n[output]\ndir = \"o\"\nformats = [\"h5\", \"mesh\"]\n",
    )
    .unwrap();
    let (code, _, err) = romflex(&["simulate", "s.toml"], &dir);
    assert_eq!(code, 0, "{err}");
    let t = romflex::io::hdf5::read_trajectory(&dir.join("o/trajectory.h5")).unwrap();
    assert_eq!(t.frames.len(), 4);
    assert_eq!(t.tets.len(), 4 * 24);
    let last = romflex::mesh::io::read_mesh(&dir.join("o/frame_00003.mesh"))
        .unwrap()
        .mesh;
    let flat: Vec<f64> = last.vertices.iter().flatten().copied().collect();
    assert!(
        flat.iter()
            .zip(&t.frames[3].1)
            .all(|(a, b)| a.to_bits() == b.to_bits())
    );
    assert!((t.frames[3].0 - 0.03).abs() < 1e-15);
}

#[test]
fn modes_json_reports_eigenvalues_residuals_and_timings() {
    let dir = tmp("modes");
    let mesh = romflex::mesh::generate::box_mesh([1.0, 0.5, 0.5], [6, 3, 3]).unwrap();
    std::fs::write(
        dir.join("b.mesh"),
        romflex::mesh::io::medit::write(&mesh, None),
    )
    .unwrap();
    for kind in ["skinning", "displacement"] {
        let (code, out, err) = romflex(
            &["modes", "b.mesh", "--kind", kind, "-m", "8", "--json"],
            &dir,
        );
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        let vals: Vec<f64> = v["eigenvalues"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(vals.len(), 8);
        assert!(vals.windows(2).all(|w| w[0] <= w[1]), "ascending");
        assert!(vals[0].abs() < 1e-9 * vals[7], "the kernel shows up as ≈ 0");
        assert!(
            v["residuals"]
                .as_array()
                .unwrap()
                .iter()
                .all(|r| r.as_f64().unwrap() < 1e-10)
        );
        // Every phase was timed and lies inside the total.
        let total = v["seconds"]["total"].as_f64().unwrap();
        for k in ["assembly", "factorization", "eigensolve"] {
            let t = v["seconds"][k].as_f64().unwrap();
            assert!(t > 0.0 && t <= total, "{k}: {t} of {total}");
        }
    }
    for want in [false, true] {
        let (code, out, err) = romflex(
            &["modes", "b.mesh", "-m", "6", "--cache", "cache", "--json"],
            &dir,
        );
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(
            v["cached"], want,
            "the second run must read the cached basis"
        );
    }
    let (code, _, err) = romflex(&["modes", "b.mesh", "-m", "500"], &dir);
    assert_eq!(code, 1);
    assert!(err.contains("modes") && err.lines().count() == 1, "{err}");
    let (code, _, err) = romflex(&["modes", "b.mesh", "--poisson", "0.5"], &dir);
    assert_eq!(code, 1);
    assert!(err.contains("poisson"), "{err}");
}

const REDUCED_SCENE: &str = r#"
[mesh]
box = { size = [1.0, 0.2, 0.2], cells = [8, 2, 2] }
[material]
model = "arap"
youngs = 5e6
poisson = 0.0
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
integrator = "reduced"
steps = 8
# This stiff pinned beam needs up to ~60 local-global iterations per step (judged on each
# step's own change).
max_iters = 200
[subspace]
kind = "skinning"
modes = 3
clusters = 12
[output]
dir = "frames"
every = 4
formats = ["vtu"]
"#;

#[test]
fn simulate_reduced_scene_reports_its_subspace() {
    let dir = tmp("reduced_sim");
    std::fs::write(dir.join("r.toml"), REDUCED_SCENE).unwrap();
    let (code, out, err) = romflex(&["simulate", "r.toml", "--json"], &dir);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["integrator"], "reduced");
    assert_eq!(v["subspace"]["dim"], 36);
    assert!(v["subspace"]["clusters"].as_u64().unwrap() >= 12);
    assert_eq!(v["frames"], 3);
    assert!(dir.join("frames/frame_00002.vtu").exists());
    assert!(dir.join("frames/frames.pvd").exists());
}

#[test]
fn bench_json_has_the_sweep_and_writes_a_plot() {
    let dir = tmp("bench");
    std::fs::write(dir.join("b.toml"), REDUCED_SCENE).unwrap();
    let (code, out, err) = romflex(
        &[
            "bench",
            "b.toml",
            "--modes",
            "2,3",
            "--clusters",
            "4,12",
            "--json",
            "--plot",
            "p.png",
        ],
        &dir,
    );
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4);
    for r in runs {
        for k in [
            "modes",
            "clusters",
            "precompute_s",
            "ms_per_step",
            "max_rel_error",
        ] {
            assert!(
                r[k].as_f64().is_some_and(|x| x.is_finite() && x > 0.0),
                "{k}: {r}"
            );
        }
    }
    for r in runs {
        // The error budget: each part a difference of two runs, so together they bound the
        // trajectory error (triangle inequality), and no run beats the projection floor.
        let f = |k: &str| r[k].as_f64().unwrap();
        let parts = f("galerkin_rel_error") + f("cubature_rel_error") + f("convergence_rel_error");
        assert!(f("trajectory_rel_error") <= parts * (1.0 + 1e-9), "{r}");
        assert!(
            f("galerkin_rel_error") >= f("projection_rel_error") * (1.0 - 1e-9),
            "{r}"
        );
        assert_eq!(r["unconverged_steps"], 0, "{r}");
        // Error over time: one value a step, whose mean square is the trajectory error's.
        let e: Vec<f64> = r["error_over_time"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(e.len() as u64, v["steps"].as_u64().unwrap());
        let ms = e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64;
        assert!(
            (ms.sqrt() / f("trajectory_rel_error") - 1.0).abs() < 1e-9,
            "{r}"
        );
    }
    assert_eq!(v["reference_unconverged_steps"], 0);
    assert!(std::fs::metadata(dir.join("p.png")).unwrap().len() > 1000);
    assert_eq!(v["error_plot"], "p_error_over_time.png");
    assert!(
        std::fs::metadata(dir.join("p_error_over_time.png"))
            .unwrap()
            .len()
            > 1000
    );

    // A sweep of one setting is one point per line: it plots (it failed with "no finite data
    // to plot" before), and a stored reference is reused (same errors, bit for bit).
    let one = |extra: &[&str]| {
        let mut args = vec![
            "bench",
            "b.toml",
            "--modes",
            "3",
            "--clusters",
            "12",
            "--json",
            "--plot",
            "one.png",
            "--reference",
            "ref/b.rfsnap",
        ];
        args.extend_from_slice(extra);
        let (code, out, err) = romflex(&args, &dir);
        assert_eq!(code, 0, "{err}");
        serde_json::from_str::<serde_json::Value>(&out).unwrap()
    };
    let first = one(&[]);
    assert!(std::fs::metadata(dir.join("one.png")).unwrap().len() > 1000);
    assert!(dir.join("ref/b.rfsnap").exists() && dir.join("ref/b.json").exists());
    let again = one(&["--no-budget"]);
    assert_eq!(
        first["runs"][0]["trajectory_rel_error"],
        again["runs"][0]["trajectory_rel_error"]
    );
    assert!(again["runs"][0].get("galerkin_rel_error").is_none());
    assert_eq!(
        first["full_ms_per_step"], again["full_ms_per_step"],
        "read back, not re-run"
    );
}

#[test]
fn modes_out_writes_a_basis_that_reads_back_bit_exactly() {
    let dir = tmp("modes_out");
    let mesh = romflex::mesh::generate::box_mesh([1.0, 0.3, 0.2], [6, 3, 2]).unwrap();
    std::fs::write(
        dir.join("b.mesh"),
        romflex::mesh::io::medit::write(&mesh, None),
    )
    .unwrap();
    let mut files = vec!["w.rfxm"];
    if cfg!(feature = "hdf5") {
        files.push("w.h5");
    }
    let mut bases = Vec::new();
    for f in &files {
        let (code, out, err) = romflex(
            &[
                "modes", "b.mesh", "--kind", "skinning", "-m", "4", "--out", f, "--json",
            ],
            &dir,
        );
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        let m = romflex::subspace::cache::load_modes(&dir.join(f), mesh.num_vertices()).unwrap();
        let json_vals: Vec<f64> = v["eigenvalues"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        // (serde_json's float parsing is correct to an ulp, not bit exact.)
        for (a, b) in m.pairs.values.iter().zip(&json_vals) {
            assert!((a - b).abs() <= 1e-14 * a.abs().max(1.0), "{f}: {a} vs {b}");
        }
        bases.push(m);
    }
    for m in &bases[1..] {
        assert_eq!(
            m.pairs.vectors, bases[0].pairs.vectors,
            "formats agree bit for bit"
        );
        assert_eq!(m.dofs.free_vertices, bases[0].dofs.free_vertices);
    }
    if !cfg!(feature = "hdf5") {
        let (code, _, err) = romflex(&["modes", "b.mesh", "-m", "2", "--out", "x.h5"], &dir);
        assert_eq!(code, 1);
        assert!(err.contains("hdf5"), "{err}");
    }
}

/// Trajectory error of the rig demo's reduced rows: measured 0.94 (skinning) and 0.99 (POD of
/// another motion); issue 14 is about bringing these down.
const RIG_DEMO_BOUND: f64 = 1.5;

#[test]
fn rig_demo_and_rigged_scenes_write_the_whole_animation() {
    let dir = tmp("rig");
    // The shipped rig demo: frames, OBJ surfaces and the jiggle plot; secondary motion after
    // the rig has stopped.
    let (code, out, err) = romflex(&["demo", "--rig", "--out", "demo", "--json"], &dir);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["rig"]["bones"], 2);
    assert_eq!(v["rig"]["secondary"], true);
    assert!(v["max_secondary_after_stop"].as_f64().unwrap() > 1e-3);
    assert!(dir.join("demo/frames.pvd").exists() && dir.join("demo/surface_00050.obj").exists());
    assert!(
        std::fs::metadata(dir.join("demo/rig_jiggle.png"))
            .unwrap()
            .len()
            > 1000
    );
    // And the demo table: full space, skinning and POD of another motion, with its pictures.
    let kinds: Vec<&str> = v["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["kind"].as_str().unwrap())
        .collect();
    assert_eq!(
        kinds,
        ["full space", "skinning eigenmodes", "POD (other motion)"]
    );
    for r in &v["runs"].as_array().unwrap()[1..] {
        let e = r["trajectory_error"].as_f64().unwrap();
        assert!(e.is_finite() && e < RIG_DEMO_BOUND, "{r}");
        assert_eq!(r["unconverged_steps"], 0, "{r}");
    }
    for f in [
        "demo.gif",
        "demo.png",
        "error_over_time.png",
        "skinning.glb",
    ] {
        assert!(dir.join("demo").join(f).exists(), "{f}");
    }

    // The same rig played alone: an OBJ sequence of the surface that is the rig's motion.
    let scene =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("data/demo_rig.toml"))
            .unwrap()
            .replace("leak = true", "secondary = false")
            .replace("steps = 250", "steps = 20")
            .replace("romflex-rig-demo", "alone");
    std::fs::write(dir.join("alone.toml"), scene).unwrap();
    let (code, out, err) = romflex(&["simulate", "alone.toml", "--json"], &dir);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["rig"]["secondary"], false);
    assert!(v["subspace"].is_null(), "nothing but the rig is built");
    let obj = std::fs::read_to_string(dir.join("alone/surface_00004.obj")).unwrap();
    assert!(obj.lines().any(|l| l.starts_with("f ")));
}

#[test]
fn render_and_convert_write_pictures_and_gltf() {
    let dir = tmp("render");
    let scene = r#"
[mesh]
box = { size = [1.0, 0.2, 0.2], cells = [6, 2, 2] }
[material]
model = "arap"
youngs = 1e4
poisson = 0.3
density = 1000.0
[[pin]]
axis = "x"
below = 0.0
[solve]
integrator = "full"
dt = 0.01
steps = 8
[output]
dir = "ignored"
every = 2
"#;
    std::fs::write(dir.join("s.toml"), scene).unwrap();
    let (code, out, err) = romflex(
        &[
            "render",
            "s.toml",
            "--formats",
            "gif,png,gltf",
            "--out",
            "pics",
        ],
        &dir,
    );
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("rendered 5 frames"), "{out}");
    assert_eq!(
        &std::fs::read(dir.join("pics/motion.gif")).unwrap()[..4],
        b"GIF8"
    );
    assert!(dir.join("pics/frame_00004.png").exists());
    common::validate_gltf(&[&dir.join("pics/motion.glb")]);
    let (code, _, err) = romflex(&["render", "s.toml", "--formats", "jpeg"], &dir);
    assert_ne!(code, 0);
    assert!(err.contains("jpeg"), "{err}");

    let (code, _, err) = romflex(&["convert", "pics/../s.toml", "x.glb"], &dir);
    assert_ne!(code, 0, "a scene is not a mesh: {err}");
    std::fs::write(
        dir.join("cube.mesh"),
        romflex::mesh::io::medit::write(
            &romflex::mesh::generate::box_mesh([1.0, 1.0, 1.0], [2, 2, 2]).unwrap(),
            None,
        ),
    )
    .unwrap();
    let (code, out, err) = romflex(&["convert", "cube.mesh", "cube.glb"], &dir);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("48 triangles"), "{out}");
    common::validate_gltf(&[&dir.join("cube.glb")]);
}

#[test]
fn optimize_writes_a_reproducible_gait_that_scenes_replay() {
    let dir = tmp("optimize");
    let scene = common::quadruped_scene(
        0.8,
        "[output]\ndir = \"out\"\nformats = [\"vtu\"]\nevery = 20\n",
    )
    .replace("cells = [12, 6, 5]", "cells = [8, 4, 3]")
    .replace("steps = 150", "steps = 80")
    .replace("modes = 8", "modes = 6")
    .replace("clusters = 30", "clusters = 20")
    .replace("modes = [0, 1, 2, 3]", "modes = [0, 1, 2]")
    .replace("points = 40", "points = 24");
    std::fs::write(dir.join("walk.toml"), &scene).unwrap();
    let args = [
        "optimize",
        "walk.toml",
        "--generations",
        "3",
        "--population",
        "6",
        "--seed",
        "0",
        "--json",
    ];
    let (code, out, err) = romflex(&args, &dir);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("one JSON object");
    assert_eq!(v["generations"].as_array().unwrap().len(), 3);
    let best = v["best"]["objective"].as_f64().unwrap();
    assert!(best >= v["initial"]["objective"].as_f64().unwrap());
    assert!(best > 0.0, "the search found no forward gait: {best}");
    for f in [
        "gait.json",
        "com_path.png",
        "objective.png",
        "optimize.json",
        "frame_00004.vtu",
    ] {
        assert!(dir.join("out").join(f).exists(), "{f} missing");
    }
    // The same seed (0 is a seed, not "from the clock") repeats the search exactly.
    let gait = std::fs::read_to_string(dir.join("out/gait.json")).unwrap();
    let (code, again, err) = romflex(&args, &dir);
    assert_eq!(code, 0, "{err}");
    let w: serde_json::Value = serde_json::from_str(again.trim()).unwrap();
    assert_eq!(v["best_signal"], w["best_signal"]);
    assert_eq!(
        gait,
        std::fs::read_to_string(dir.join("out/gait.json")).unwrap()
    );
    // A scene that loads the gait file replays the best rollout exactly.
    let replay = scene.replace(
        "[actuation]\nmodes = [0, 1, 2]",
        "[actuation]\nmodes = [0, 1, 2]\ngait = \"out/gait.json\"",
    );
    let s = romflex::scene::Scene::from_str(&replay, &dir.join("replay.toml")).unwrap();
    let walker = romflex::gait::scene::scene_walker(&s).unwrap();
    let r = walker.walker.rollout(&walker.signal).unwrap();
    assert_eq!(
        r.objective.to_bits(),
        best.to_bits(),
        "{} vs {best}",
        r.objective
    );
}
