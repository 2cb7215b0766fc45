#!/usr/bin/env python3
"""Writes data/fish/exercise_{1,2}.json: animations of cd_fish's two-bone skeleton rig (from
../shared/data/cd_fish/skeleton_rig.json) that POD trains on (`subspace.snapshot_scenes` of
data/bench_fish_rig.toml), so that the swim is tested out of sample. Run from the repository
root.

An exercise moves every degree of freedom of the rig on its own frequency and phase, so that no
two of them are correlated in the snapshots: the whole fish translates along all three axes,
and each bone turns about its own rest origin about all three axes (the head little, the tail
more). It knows nothing of the swim but the rig: no axis, speed or frame of the swim is used.
Frames are world transforms P = T(t) P0 (fast_cody's layout, file units), one per 0.01 s.
"""
import json
import math

FRAMES = 120
DT = 0.01


def rotation(v):
    """Rotation matrix of the rotation vector v (axis × angle), by Rodrigues' formula."""
    th = math.sqrt(sum(x * x for x in v))
    if th < 1e-15:
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    k = [x / th for x in v]
    c, s = math.cos(th), math.sin(th)
    kx = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]]
    kk = [[sum(kx[i][m] * kx[m][j] for m in range(3)) for j in range(3)] for i in range(3)]
    return [[(1.0 if i == j else 0.0) + s * kx[i][j] + (1 - c) * kk[i][j] for j in range(3)]
            for i in range(3)]


def compose(a, b):
    """(3 × 4 affine a) ∘ (3 × 4 affine b)."""
    return [[sum(a[r][m] * b[m][c] for m in range(3)) + (a[r][3] if c == 3 else 0.0)
             for c in range(4)] for r in range(3)]


def wave(amplitudes, periods, phases, t):
    # Each signal eases in over its first period, so the rig starts at rest.
    ease = lambda p: min(1.0, t / p) ** 2
    return [a * ease(p) * math.sin(2 * math.pi * t / p + f)
            for a, p, f in zip(amplitudes, periods, phases)]


def animation(rest, translation, turns):
    """turns[k] = (amplitudes, periods, phases) of bone k's rotation vector."""
    frames = []
    for f in range(FRAMES + 1):
        t = f * DT
        d = wave(*translation, t)
        bones = []
        for k, p0 in enumerate(rest):
            origin = [p0[r][3] for r in range(3)]
            r = rotation(wave(*turns[k], t))
            # x -> R (x - o) + o + d
            shift = [origin[i] - sum(r[i][j] * origin[j] for j in range(3)) + d[i]
                     for i in range(3)]
            t_k = [r[i] + [shift[i]] for i in range(3)]
            bones.append(compose(t_k, p0))
        frames.append(bones)
    return {"P": frames}


def main():
    rig = json.load(open("../shared/data/cd_fish/skeleton_rig.json"))
    rest = rig["p0"]
    # File units: the fish is ~7.6 units tall (scaled to 1 m by the scenes).
    ex1 = animation(rest,
                    ([1.2, 0.9, 1.5], [0.9, 1.3, 0.7], [0.0, 1.0, 2.0]),
                    [([0.03, 0.04, 0.02], [0.65, 0.5, 0.85], [0.5, 2.0, 1.0]),
                     ([0.12, 0.08, 0.10], [0.55, 0.8, 0.45], [0.0, 1.0, 2.0])])
    ex2 = animation(rest,
                    ([0.8, 1.4, 1.0], [0.6, 0.75, 1.1], [2.0, 0.0, 1.0]),
                    [([0.04, 0.02, 0.03], [0.45, 0.95, 0.6], [1.0, 0.0, 2.5]),
                     ([0.08, 0.12, 0.14], [0.7, 0.4, 0.6], [2.0, 0.5, 1.5])])
    for name, anim in [("exercise_1", ex1), ("exercise_2", ex2)]:
        with open(f"data/fish/{name}.json", "w") as f:
            json.dump(anim, f)


if __name__ == "__main__":
    main()
