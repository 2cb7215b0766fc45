//! Training throughput of the MLPs romflex trains, in burn (flex CPU backend, autodiff), as
//! issue 17 defines it: Adam on a plain regression loss, batch 4096, f32, samples = point
//! evaluations per second. Architectures: LiCROM's 3 → 60×5 → 60 (ELU), a 3 → 64 → 64 → 12
//! MLP, and CROM's decoder at r = 4, (3 + 4) → 64×5 → 3. The PyTorch figures printed beside
//! them are the measurements on this machine (PyTorch 2.15 CPU, 2 threads);
//! `scripts/torch_throughput.py` runs the same three cases in PyTorch, to be run right beside
//! this bench (this machine's speed drifts by up to 2× within an hour).
//! Each case runs `--repeats` times (default 3) and prints the median and the range, for
//! romflex's ELU (`field::activate`, the fused kernels of `fused_elu`) and, as the in-process
//! baseline, burn's own `elu`.
//! Run: `cargo bench -p romflex-training --bench throughput [-- --steps N --repeats R]`; on a
//! GPU, `cargo bench -p romflex-training --features wgpu --bench throughput -- --device wgpu`.

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use romflex_training::Activation;
use romflex_training::device::TrainDevice;
use romflex_training::field::{FieldNet, activate, init_layers, to_f32};
use std::time::Instant;

const BATCH: usize = 4096;

fn uniform(count: usize, seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..count)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Samples per second over `steps` Adam steps (after 5 warm-up steps), with `act` between
/// the layers.
fn samples_per_second(
    device: &Device,
    sizes: &[usize],
    steps: usize,
    act: fn(Tensor<2>) -> Tensor<2>,
) -> f64 {
    let device = device.clone();
    let (n_in, n_out) = (sizes[0], *sizes.last().unwrap());
    let mut net = FieldNet {
        layers: init_layers(sizes, Activation::Elu, 1, &device),
    };
    let mut optim = AdamConfig::new().init();
    let x = Tensor::<2>::from_data(
        TensorData::new(uniform(BATCH * n_in, 1), [BATCH, n_in]),
        &device,
    );
    let y = Tensor::<2>::from_data(
        TensorData::new(uniform(BATCH * n_out, 2), [BATCH, n_out]),
        &device,
    );
    let mut step = |net: FieldNet| -> (FieldNet, Tensor<1>) {
        let last = net.layers.len() - 1;
        let mut h = x.clone();
        for (l, layer) in net.layers.iter().enumerate() {
            let z = layer.forward(h);
            h = if l < last { act(z) } else { z };
        }
        let loss = (h - y.clone()).square().mean();
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        (optim.step(1e-3, net, grads), loss.detach())
    };
    for _ in 0..5 {
        net = step(net).0;
    }
    let t = Instant::now();
    let mut last = None;
    for _ in 0..steps {
        let (n, loss) = step(net);
        net = n;
        last = Some(loss);
    }
    // Reading the last loss waits for all queued work.
    let value = to_f32(last.expect("steps ≥ 1").into_data()).expect("loss")[0];
    assert!(value.is_finite());
    (steps * BATCH) as f64 / t.elapsed().as_secs_f64()
}

fn arg(args: &[String], name: &str, default: usize) -> usize {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// Median and range of `repeats` runs.
fn measure(repeats: usize, mut run: impl FnMut() -> f64) -> (f64, f64, f64) {
    let mut runs: Vec<f64> = (0..repeats.max(1)).map(|_| run()).collect();
    runs.sort_by(f64::total_cmp);
    (runs[runs.len() / 2], runs[0], runs[runs.len() - 1])
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    let steps = arg(&args, "--steps", 50);
    let repeats = arg(&args, "--repeats", 3);
    let device = match args
        .iter()
        .position(|a| a == "--device")
        .and_then(|i| args.get(i + 1))
    {
        None => TrainDevice::Cpu,
        Some(name) => serde_json::from_value(serde_json::Value::String(name.clone()))
            .map_err(|_| format!("--device {name}: expected cpu or wgpu"))?,
    };
    let device = device.autodiff().map_err(|e| e.to_string())?;
    let cases: [(&str, Vec<usize>, Option<f64>); 3] = [
        (
            "LiCROM 3 → 60×5 → 60 (ELU)",
            vec![3, 60, 60, 60, 60, 60, 60],
            Some(355e3),
        ),
        ("MLP 3 → 64 → 64 → 12", vec![3, 64, 64, 12], Some(1.0e6)),
        (
            "CROM decoder 7 → 64×5 → 3",
            vec![7, 64, 64, 64, 64, 64, 3],
            None,
        ),
    ];
    println!(
        "{:<30} {:>22} {:>22} {:>9} {:>10} {:>8}",
        "network (median, range)",
        "burn samples/s",
        "with burn's elu",
        "speed-up",
        "PyTorch",
        "ratio"
    );
    let romflex_elu: fn(Tensor<2>) -> Tensor<2> = |z| activate(Activation::Elu, z);
    let burn_elu: fn(Tensor<2>) -> Tensor<2> = |z| burn::tensor::activation::elu(z, 1.0);
    let show = |(m, lo, hi): (f64, f64, f64)| {
        format!("{:.0}k ({:.0}–{:.0}k)", m / 1e3, lo / 1e3, hi / 1e3)
    };
    for (name, sizes, torch) in cases {
        let ours = measure(repeats, || {
            samples_per_second(&device, &sizes, steps, romflex_elu)
        });
        let theirs = measure(repeats, || {
            samples_per_second(&device, &sizes, steps, burn_elu)
        });
        println!(
            "{:<30} {:>22} {:>22} {:>8.2}× {:>10} {:>8}",
            name,
            show(ours),
            show(theirs),
            ours.0 / theirs.0,
            torch.map_or("-".into(), |t| format!("{:.0}k", t / 1e3)),
            torch.map_or("-".into(), |t| format!("{:.2}×", ours.0 / t))
        );
    }
    Ok(())
}
