//! Shape-space training throughput (release, feature `train`): 300 steps of the shipped box
//! family's configuration (data/shape_space/box.toml: 4 shapes × 1024 Monte-Carlo points per
//! step, 20 functions, Fourier features + 4 × 64 ELU layers, values and three forward-mode
//! tangents per point), reported as point evaluations per second and seconds per step, and the
//! time the full schedule would take at that rate.
//! Run: `cargo bench --features train --bench shape_space_training`.

use romflex::shape_space::train::ShapeTrainJob;
use std::path::Path;

fn main() {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/shape_space/box.toml");
    let mut job = ShapeTrainJob::load(&config).expect("box config");
    let full_steps = job.config.schedule.steps;
    job.config.schedule.steps = 300;
    let out = std::env::temp_dir().join("romflex-bench-shape-space");
    std::fs::create_dir_all(&out).unwrap();
    job.config.output.model = out.join("box_field.json");
    job.config.output.loss_plot = None;
    job.config.output.checkpoints = None;
    let report = job.run(false, |_, _| {}).expect("training");
    let per_step = report.training_s / report.steps_run as f64;
    println!(
        "box family, {} functions: {} steps in {:.2} s = {:.1} ms/step, {:.3e} point evaluations/s",
        job.config.network.functions,
        report.steps_run,
        report.training_s,
        1e3 * per_step,
        report.samples_per_second
    );
    println!(
        "the full schedule ({full_steps} steps) at this rate: {:.1} min",
        per_step * full_steps as f64 / 60.0
    );
}
