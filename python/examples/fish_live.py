"""Notebook-style: cd_fish driven live by a hand-made two-bone tail wag, frames written as OBJ.

    python python/examples/fish_live.py [--data ../shared/data/cd_fish] [--out fish_frames]

Loads the tet mesh and the rig file's render surface, makes skinning weights by hand (head bone
and tail bone, blended along the body), steps a rig-orthogonal skinning-eigenmode Sim with the
pose of each frame (as a viewer would hand over the handle an artist drags) and writes the
render surface, carried by the tets it sits in, every few frames.
"""

import argparse
import pathlib
import time

import numpy as np

import romflex

ap = argparse.ArgumentParser()
here = pathlib.Path(__file__).resolve()
ap.add_argument("--data", default=here.parents[3] / "shared" / "data" / "cd_fish", type=pathlib.Path)
ap.add_argument("--out", default="fish_frames", type=pathlib.Path)
ap.add_argument("--frames", default=200, type=int)
args = ap.parse_args()

V, T = romflex.read_mesh(args.data / "cd_fish.msh")
rig = romflex.read_rig(args.data / "skeleton_rig.json")
# Unit height, centred (fast_cody's normalization); the render surface goes along.
lo, hi = V.min(0), V.max(0)
scale, center = 1.0 / (hi[1] - lo[1]), 0.5 * (lo + hi)
V = (V - center) * scale
surface = (rig["V"] - center) * scale

# Hand-made weights: the fish's long axis is the one of largest extent.
axis = int(np.argmax(V.max(0) - V.min(0)))
s = (V[:, axis] - V[:, axis].min()) / np.ptp(V[:, axis])
tail = np.clip((s - 0.35) / 0.4, 0.0, 1.0)
tail = tail * tail * (3 - 2 * tail)  # smoothstep
W = np.c_[1.0 - tail, tail]

t0 = time.perf_counter()
sim = romflex.Sim(V, T, youngs=1e4, density=1e3, rig_weights=W, leak_time=1e-3, modes=16,
                  clusters=100)
print(f"{sim}: precompute {sim.precompute_s:.2f} s")
embed = romflex.SurfaceMap(V, T, surface)

# The tail bone turns about the vertical axis through the body's middle.
up = 1
pivot = np.zeros(3)
def wag(t):
    a = 0.35 * np.sin(2 * np.pi * t / 0.8)
    c, sn = np.cos(a), np.sin(a)
    R = np.eye(3)
    i, j = [d for d in range(3) if d != up]
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -sn, sn, c
    P = np.tile(np.eye(3, 4), (2, 1, 1))
    P[1, :, :3] = R
    P[1, :, 3] = pivot - R @ pivot
    return P

args.out.mkdir(parents=True, exist_ok=True)
steps, converged, rig_max, sec_max = [], 0, 0.0, 0.0
for f in range(1, args.frames + 1):
    t = time.perf_counter()
    converged += sim.step(wag(f * 0.01))[1]
    steps.append(time.perf_counter() - t)
    if f % 10 == 0:
        u = np.linalg.norm(sim.secondary_displacement(), axis=1).max()
        rig_max = max(rig_max, np.linalg.norm(sim.positions() - V, axis=1).max())
        sec_max = max(sec_max, u)
        x = embed.apply(sim.positions())
        with open(args.out / f"frame_{f:04d}.obj", "w") as out:
            out.writelines(f"v {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}\n" for p in x)
            out.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in rig["F"])
print(f"{args.frames} frames ({converged} converged), median step {1e3 * np.median(steps):.3f} ms "
      f"from Python; displacement up to {rig_max:.3f}, of it secondary up to {sec_max:.3f} "
      f"(unit height); OBJ frames in {args.out}/")
