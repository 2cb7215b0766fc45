//! `romflex tune`: the coarse-to-fine search lands on the exhaustive grid's cheapest feasible
//! setting (or within 10 % of its cost), on synthetic error tables with a known answer and on a
//! real scene against its full-space reference.

mod common;

use romflex::tune::{Candidate, search};

fn candidate(m: usize, c: usize, error: f64, cost: f64) -> Candidate {
    Candidate {
        modes: m,
        clusters: c,
        dim: 12 * m,
        clusters_used: c,
        trajectory_rel_error: error,
        ms_per_step: cost * 1e-6,
        mean_iterations: 10.0,
        cost,
        unconverged_steps: 0,
    }
}

#[test]
fn the_search_finds_the_cheapest_feasible_grid_setting() {
    let modes = [4, 8, 12, 16, 24, 32, 48, 64];
    let clusters = [25, 50, 100, 200, 400, 800];
    // Errors fall with both counts (a subspace floor plus a cubature term); cost grows with both.
    let error = |m: usize, c: usize| 2.0 / m as f64 + 3.0 / c as f64;
    let cost = |m: usize, c: usize| (m * c + m * m) as f64;
    for target in [0.6, 0.3, 0.2, 0.15, 0.12, 0.1, 0.07] {
        let mut runs = 0;
        let (chosen, evaluated) = search(&modes, &clusters, target, None, |m, c| {
            runs += 1;
            Ok(candidate(m, c, error(m, c), cost(m, c)))
        })
        .unwrap();
        assert_eq!(runs, evaluated.len(), "each setting runs once");
        let best = modes
            .iter()
            .flat_map(|&m| clusters.iter().map(move |&c| (m, c)))
            .filter(|&(m, c)| error(m, c) <= target)
            .map(|(m, c)| cost(m, c))
            .fold(f64::INFINITY, f64::min);
        match chosen {
            Some(ch) => {
                assert!(ch.trajectory_rel_error <= target);
                assert!(
                    ch.cost <= 1.1 * best,
                    "target {target}: {} vs {best}",
                    ch.cost
                );
                assert!(
                    runs < modes.len() * clusters.len(),
                    "the search is not exhaustive"
                );
            }
            None => assert!(
                best.is_infinite(),
                "target {target}: feasible {best} missed"
            ),
        }
    }
}

#[test]
fn tune_matches_an_exhaustive_sweep_on_a_rigged_bar() {
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/demo_rig.toml"),
    )
    .unwrap()
    .replace("cells = [20, 4, 4]", "cells = [10, 2, 2]")
    .replace("steps = 250", "steps = 40");
    let (scene, _) = common::load(&text);
    let report = romflex::tune::tune(&scene, 0.5, None, None, true, |_| {}).unwrap();
    let chosen = report
        .chosen
        .expect("the grid holds a setting with error 0.5");
    assert!(chosen.trajectory_rel_error <= 0.5 && chosen.unconverged_steps == 0);
    let ratio = report.cost_ratio_to_exhaustive.unwrap();
    assert!(ratio <= 1.1, "{ratio}");
    assert!(report.evaluated.len() < report.exhaustive_settings);
    let snippet = report.snippet.unwrap();
    assert!(snippet.contains(&format!("modes = {}", chosen.modes)));
    // The snippet is a valid [subspace] for the scene.
    let replaced = text
        .replace("modes = 12", &format!("modes = {}", chosen.modes))
        .replace("clusters = 50", &format!("clusters = {}", chosen.clusters));
    common::load(&replaced);
}

/// `modes = "auto"`: a run picks the modes and clusters tune picks on a reference of
/// `tune_steps` steps, says so in its report, and simulates with them; impossible targets and
/// "auto" where it means nothing are errors naming the key.
#[test]
fn simulate_resolves_auto_modes_with_tune() {
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/demo_rig.toml"),
    )
    .unwrap()
    .replace("cells = [20, 4, 4]", "cells = [10, 2, 2]")
    .replace("steps = 250", "steps = 50");
    let auto = text.replace(
        "modes = 12",
        "modes = \"auto\"\ntarget_error = 0.5\ntune_steps = 40",
    );
    let (mut scene, _) = common::load(&auto);
    let out = std::env::temp_dir().join(format!("romflex-auto-{}", std::process::id()));
    scene.spec.output.dir = out.clone();
    let report =
        romflex::run::run_scene(&scene, |_| {}, &indicatif::ProgressBar::hidden()).unwrap();
    let choice = report.auto_subspace.expect("modes = \"auto\" was resolved");
    // The same choice as tune on the first 40 steps of the scene with its modes named.
    let (short, _) = common::load(&text.replace("steps = 50", "steps = 40"));
    let tuned = romflex::tune::tune(&short, 0.5, None, None, false, |_| {})
        .unwrap()
        .chosen
        .unwrap();
    assert_eq!(
        (choice.modes, choice.clusters),
        (tuned.modes, tuned.clusters)
    );
    assert_eq!(choice.reference_steps, 40);
    assert!(choice.trajectory_rel_error <= 0.5);
    let sub = report.subspace.expect("a reduced run");
    assert_eq!(sub.dim, 12 * choice.modes);
    assert_eq!(report.steps, 50);
    std::fs::remove_dir_all(out).ok();

    let err = |t: &str| {
        let (s, _) = common::load(t);
        romflex::run::run_scene(&s, |_| {}, &indicatif::ProgressBar::hidden())
            .unwrap_err()
            .to_string()
    };
    let impossible = auto.replace("target_error = 0.5", "target_error = 1e-9");
    assert!(err(&impossible).contains("subspace.target_error"));
    let parse_err = |t: &str| {
        romflex::scene::Scene::from_str(t, std::path::Path::new("t.toml"))
            .unwrap_err()
            .to_string()
    };
    assert!(
        parse_err(&text.replace("modes = 12", "modes = 12\ntarget_error = 0.1"))
            .contains("subspace.target_error")
    );
    assert!(parse_err(&text.replace("modes = 12", "modes = \"many\"")).contains("\"auto\""));
}
