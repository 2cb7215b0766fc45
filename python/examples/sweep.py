"""A parameter sweep of rollouts as picklable jobs, on Ray and on Python's process pool: the same
job function, no scheduler of our own. `ray.init()` starts a local cluster on this machine; on a
real cluster `ray.init(address="auto")` runs the same code.

    python python/examples/sweep.py [--engine ray|pool|both] [--workers 2]

Each job is (Young's modulus, leak time) for the rigged bar of the tests: it builds its Sim with
`cache_dir` pointing at the modes the parent computed once, so workers read the basis instead of
recomputing it (the cache is keyed by mesh, material and options, so a job whose material
differs computes and stores its own), runs 100 steps of a swing, and returns the tip's peak
secondary motion with the run's final state (a dict of numpy arrays: picklable, so a worker can
hand it back to continue the run elsewhere).
"""

import argparse
import concurrent.futures
import multiprocessing
import pathlib
import tempfile
import time

import numpy as np

import romflex


def bar(cells=(16, 3, 3)):
    """A 1 × 0.2 × 0.2 bar of tets, from romflex's test helper layout."""
    nx, ny, nz = cells
    xs = [np.linspace(0, s, c + 1) for s, c in zip((1.0, 0.2, 0.2), cells)]
    V = np.array([[x, y, z] for x in xs[0] for y in xs[1] for z in xs[2]])
    idx = lambda i, j, k: (i * (ny + 1) + j) * (nz + 1) + k
    T = []
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                c = [idx(i + a, j + b, k + d) for a in (0, 1) for b in (0, 1) for d in (0, 1)]
                for p in ([0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]):
                    t = [c[q] for q in p]
                    a, b_, cc, d = V[t]
                    if np.dot(np.cross(b_ - a, cc - a), d - a) < 0:
                        t[0], t[1] = t[1], t[0]
                    T.append(t)
    return V, np.array(T)


def swing(t):
    a = 0.5 * np.sin(2 * np.pi * t / 0.6) * (t < 0.6)
    P = np.tile(np.eye(3, 4), (2, 1, 1))
    c, s = np.cos(a), np.sin(a)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    pivot = np.array([0.0, 0.1, 0.1])
    P[1, :, :3], P[1, :, 3] = R, pivot - R @ pivot
    return P


def rollout(job):
    """One sweep point; everything it needs travels in `job` (picklable)."""
    youngs, leak_time, cache_dir = job
    V, T = bar()
    s = np.clip(V[:, 0], 0, 1)
    W = np.c_[1 - s, s]
    t0 = time.perf_counter()
    sim = romflex.Sim(V, T, youngs=youngs, density=1e3, rig_weights=W, leak_time=leak_time,
                      modes=12, clusters=40, cache_dir=cache_dir)
    setup = time.perf_counter() - t0
    tip = np.flatnonzero(V[:, 0] == 1.0)
    peak = 0.0
    for k in range(1, 101):
        sim.step(swing(0.01 * k))
        peak = max(peak, float(np.abs(sim.secondary_displacement()[tip]).max()))
    return dict(youngs=youngs, leak_time=leak_time, peak=peak, setup_s=setup,
                state=sim.state)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--engine", default="both", choices=["ray", "pool", "both"])
    ap.add_argument("--workers", default=2, type=int)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        jobs = [(e, lt, cache) for e in (2e3, 5e3, 1e4, 3e4) for lt in (1e-3, 1e-2)]
        # Fill the cache once: jobs of the same material then read their modes.
        for e in sorted({j[0] for j in jobs}):
            rollout((e, 1e-3, cache))
        results = {}
        if args.engine in ("pool", "both"):
            t = time.perf_counter()
            # Spawned, not forked: a fork of a process whose rayon threads already run would
            # leave the child without them (it would wait on them forever).
            spawn = multiprocessing.get_context("spawn")
            with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=spawn) as pool:
                results["pool"] = list(pool.map(rollout, jobs))
            print(f"process pool ({args.workers} workers): {len(jobs)} rollouts in "
                  f"{time.perf_counter() - t:.2f} s")
        if args.engine in ("ray", "both"):
            import ray

            ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
            remote = ray.remote(rollout)
            t = time.perf_counter()
            results["ray"] = ray.get([remote.remote(j) for j in jobs])
            print(f"ray (local cluster, {args.workers} CPUs): {len(jobs)} rollouts in "
                  f"{time.perf_counter() - t:.2f} s")
            ray.shutdown()
        first = next(iter(results.values()))
        for r in first:
            print(f"  E = {r['youngs']:7.0f}  leak_time = {r['leak_time']:.0e}  "
                  f"tip peak secondary {r['peak']:.4f} m  (setup {r['setup_s']:.3f} s)")
        if len(results) == 2:
            same = all(a["peak"] == b["peak"] for a, b in zip(results["pool"], results["ray"]))
            print("pool and ray agree bit for bit:", same)
            assert same


if __name__ == "__main__":
    main()
