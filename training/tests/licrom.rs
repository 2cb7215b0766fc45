//! LiCROM training on synthetic snapshots: the loss falls by a large factor, runs repeat
//! bit for bit, a resumed run equals an uninterrupted one, and bad data is refused.

use romflex_training::field::FieldConfig;
use romflex_training::licrom::{Checkpoints, Schedule, TrainingSet, train};
use romflex_training::{Activation, Error};

/// Points of a 2 × 0.4 × 0.4 bar; frames mix three smooth fields (bending, twist, stretch),
/// so a field with k = 4 can represent them exactly.
fn bar_set() -> TrainingSet {
    let mut points = Vec::new();
    for i in 0..12 {
        for j in 0..4 {
            for l in 0..4 {
                points.push([
                    i as f64 * 2.0 / 11.0,
                    j as f64 * 0.4 / 3.0,
                    l as f64 * 0.4 / 3.0,
                ]);
            }
        }
    }
    let modes = |x: &[f64; 3]| {
        let (s, y, z) = (x[0] / 2.0, x[1] - 0.2, x[2] - 0.2);
        [
            [0.0, 0.0, s * s],               // bending
            [0.0, -z * s, y * s],            // twist
            [0.1 * s * (1.0 + s), 0.0, 0.0], // stretch
        ]
    };
    let frames = (0..24)
        .map(|f| {
            let t = f as f64 * 0.4;
            let c = [t.sin(), 0.5 * (1.7 * t).cos(), 0.3 * (0.6 * t).sin() + 0.1];
            points
                .iter()
                .flat_map(|x| {
                    let m = modes(x);
                    (0..3).map(move |d| (0..3).map(|a| c[a] * m[a][d]).sum::<f64>())
                })
                .collect()
        })
        .collect();
    let weights = points.iter().map(|x| 1.0 + 0.1 * x[0]).collect();
    TrainingSet {
        points,
        weights,
        frames,
    }
}

/// A run of `field()` without checkpoints.
fn train_plain(set: &TrainingSet, schedule: &Schedule) -> romflex_training::licrom::Trained {
    train(set, &field(), schedule, &Checkpoints::default(), |_| {}).unwrap()
}

fn field() -> FieldConfig {
    FieldConfig {
        k: 4,
        width: 24,
        depth: 3,
        activation: Activation::Elu,
    }
}

fn schedule(epochs: usize) -> Schedule {
    Schedule {
        epochs,
        batch_points: 64,
        batch_frames: 12,
        learning_rate: 3e-3,
        final_learning_rate: 3e-4,
        smoothness: 0.0,
        ridge: 1e-6,
        device: Default::default(),
        seed: 7,
    }
}

#[test]
fn training_lowers_the_loss_deterministically() {
    let set = bar_set();
    let a = train_plain(&set, &schedule(300));
    let first = a.history[0].loss;
    let last = a.history.last().unwrap().loss;
    assert!(
        last < first / 100.0,
        "loss fell only from {first:e} to {last:e}"
    );
    // Throughput counts every point-frame pair of every epoch once (the minibatches tile them).
    let pairs = 300.0 * (set.points.len() * set.frames.len()) as f64;
    assert!(
        (a.samples_per_second * a.seconds - pairs).abs() <= 1e-9 * pairs,
        "{} pairs/s over {} s for {pairs} pairs",
        a.samples_per_second,
        a.seconds
    );
    let b = train_plain(&set, &schedule(300));
    assert_eq!(a.weights, b.weights, "same seed, same field");
    assert_eq!(
        a.history.last().unwrap().loss,
        b.history.last().unwrap().loss
    );
}

#[test]
fn resume_continues_where_the_checkpoint_left_off() {
    let set = bar_set();
    let dir = std::env::temp_dir().join(format!("romflex-train-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let straight = train_plain(&set, &schedule(8));
    // Stop after 4 epochs (a run of 8 whose callback is cut short is the same as one killed):
    // emulate with a checkpoint every 4 epochs and a copy of the state at epoch 4.
    let ck = Checkpoints {
        dir: Some(dir.clone()),
        every: 4,
        resume: false,
    };
    let snapshot = dir.with_extension("epoch4");
    let _ = std::fs::remove_dir_all(&snapshot);
    train(&set, &field(), &schedule(8), &ck, |p| {
        if p.epoch == 3 {
            std::fs::create_dir_all(&snapshot).unwrap();
            for f in ["field.bpk", "optimizer.bpk", "state.json"] {
                std::fs::copy(dir.join(f), snapshot.join(f)).unwrap();
            }
        }
    })
    .unwrap();
    let resumed = train(
        &set,
        &field(),
        &schedule(8),
        &Checkpoints {
            dir: Some(snapshot.clone()),
            every: 4,
            resume: true,
        },
        |_| {},
    )
    .unwrap();
    assert_eq!(resumed.epochs_run, 4);
    assert_eq!(resumed.history.len(), 8);
    let (s, r) = (
        straight.history.last().unwrap().loss,
        resumed.history.last().unwrap().loss,
    );
    assert_eq!(
        s, r,
        "a resumed run replays the same batches on the same state"
    );
    // Another network cannot resume this checkpoint.
    let mut other = field();
    other.width = 8;
    let err = train(
        &set,
        &other,
        &schedule(8),
        &Checkpoints {
            dir: Some(snapshot.clone()),
            every: 4,
            resume: true,
        },
        |_| {},
    )
    .unwrap_err();
    assert!(err.to_string().contains("another network"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&snapshot);
}

#[test]
fn smoothness_term_trains_and_stays_finite() {
    let set = bar_set();
    let mut s = schedule(300);
    s.smoothness = 1e-5;
    let t = train_plain(&set, &s);
    let last = t.history.last().unwrap().loss;
    assert!(
        last.is_finite() && last < t.history[0].loss / 20.0,
        "{last}"
    );
}

#[test]
fn bad_data_and_settings_are_refused() {
    let set = bar_set();
    let run = |set: &TrainingSet, f: &FieldConfig, s: &Schedule| {
        train(set, f, s, &Checkpoints::default(), |_| {}).unwrap_err()
    };
    let mut short = set.clone();
    short.frames[3].pop();
    assert!(matches!(run(&short, &field(), &schedule(1)), Error::Data(m) if m.contains("frame 3")));
    let mut nan = set.clone();
    nan.frames[1][5] = f64::NAN;
    assert!(
        matches!(run(&nan, &field(), &schedule(1)), Error::Data(m) if m.contains("not finite"))
    );
    let mut empty = set.clone();
    empty.frames.clear();
    assert!(
        matches!(run(&empty, &field(), &schedule(1)), Error::Data(m) if m.contains("no snapshot"))
    );
    let mut w = set.clone();
    w.weights.pop();
    assert!(matches!(run(&w, &field(), &schedule(1)), Error::Data(m) if m.contains("weights")));
    let mut zero = set.clone();
    for f in &mut zero.frames {
        f.iter_mut().for_each(|v| *v = 0.0);
    }
    assert!(matches!(run(&zero, &field(), &schedule(1)), Error::Data(m) if m.contains("zero")));
    let mut f = field();
    f.k = 0;
    assert!(matches!(run(&set, &f, &schedule(1)), Error::Config(_)));
    let mut s = schedule(1);
    s.learning_rate = -1.0;
    assert!(matches!(run(&set, &field(), &s), Error::Config(m) if m.contains("learning_rate")));
}

/// Without the `wgpu` feature a GPU device is refused with the build that provides it.
#[cfg(not(feature = "wgpu"))]
#[test]
fn a_gpu_device_without_the_gpu_build_is_a_clear_error() {
    let mut s = schedule(2);
    s.device = romflex_training::device::TrainDevice::Wgpu;
    let err = train(&bar_set(), &field(), &s, &Checkpoints::default(), |_| {}).unwrap_err();
    assert!(err.to_string().contains("train-wgpu"), "{err}");
}

/// The same training code on burn's wgpu backend follows the CPU run: both start from the same
/// weights and batches, and f32 reductions in another order keep the epoch losses close. Needs
/// a wgpu adapter (any Vulkan driver; Mesa's lavapipe runs it on a CPU): without one it skips,
/// unless ROMFLEX_REQUIRE_WGPU is set. Measured on lavapipe: 4.1e-7 at worst; the bound leaves
/// room for a GPU's own reduction order.
#[cfg(feature = "wgpu")]
#[test]
fn training_on_wgpu_follows_the_cpu_run() {
    use romflex_training::device::TrainDevice;
    let mut gpu = schedule(8);
    gpu.device = TrainDevice::Wgpu;
    let set = bar_set();
    let on_gpu = match train(&set, &field(), &gpu, &Checkpoints::default(), |_| {}) {
        Ok(t) => t,
        Err(e) if std::env::var_os("ROMFLEX_REQUIRE_WGPU").is_none() => {
            eprintln!("SKIP: {e}");
            return;
        }
        Err(e) => panic!("{e}"),
    };
    let on_cpu = train_plain(&set, &schedule(8));
    let worst = on_cpu
        .history
        .iter()
        .zip(&on_gpu.history)
        .map(|(c, g)| ((c.loss - g.loss) / c.loss).abs())
        .fold(0.0f64, f64::max);
    let (first, last) = (on_cpu.history[0].loss, on_cpu.history[7].loss);
    eprintln!(
        "cpu loss {first:.4e} → {last:.4e}; worst relative gap to wgpu per epoch {worst:.2e}"
    );
    assert!(
        last < 0.5 * first,
        "the run did not train: {first} → {last}"
    );
    assert!(
        worst < 1e-5,
        "wgpu's losses part from the CPU's by {worst:.2e}"
    );
}
