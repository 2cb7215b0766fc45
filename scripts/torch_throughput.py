"""PyTorch peer of `cargo bench -p romflex-training --bench throughput`.

The same three MLPs, the same step (Adam at 1e-3, mean squared error, batch 4096, f32, ELU
between the layers, 5 warm-up steps, then `--steps` timed ones), the same unit (point
evaluations per second), the median and range of `--repeats` runs. Run it right beside the
burn bench so that both see the same machine:

    pip install torch numpy
    python scripts/torch_throughput.py --threads 2
"""

import argparse
import statistics
import time

import torch

BATCH = 4096
CASES = [
    ("LiCROM 3 → 60×5 → 60 (ELU)", [3, 60, 60, 60, 60, 60, 60]),
    ("MLP 3 → 64 → 64 → 12", [3, 64, 64, 12]),
    ("CROM decoder 7 → 64×5 → 3", [7, 64, 64, 64, 64, 64, 3]),
]


def mlp(sizes):
    layers = []
    for i, (n_in, n_out) in enumerate(zip(sizes, sizes[1:])):
        layers.append(torch.nn.Linear(n_in, n_out))
        if i < len(sizes) - 2:
            layers.append(torch.nn.ELU())
    return torch.nn.Sequential(*layers)


def samples_per_second(sizes, steps):
    torch.manual_seed(1)
    net = mlp(sizes)
    optim = torch.optim.Adam(net.parameters(), lr=1e-3)
    x = torch.rand(BATCH, sizes[0]) * 2 - 1
    y = torch.rand(BATCH, sizes[-1]) * 2 - 1

    def step():
        optim.zero_grad(set_to_none=True)
        loss = ((net(x) - y) ** 2).mean()
        loss.backward()
        optim.step()
        return loss

    for _ in range(5):
        step()
    start = time.perf_counter()
    for _ in range(steps):
        loss = step()
    value = loss.item()
    assert value == value, "loss is NaN"
    return steps * BATCH / (time.perf_counter() - start)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"PyTorch {torch.__version__}, {args.threads} threads")
    for name, sizes in CASES:
        runs = sorted(samples_per_second(sizes, args.steps) for _ in range(args.repeats))
        median = statistics.median(runs)
        print(f"{name:<30} {median / 1e3:.0f}k ({runs[0] / 1e3:.0f}–{runs[-1] / 1e3:.0f}k)")


if __name__ == "__main__":
    main()
