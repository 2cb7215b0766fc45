"""Per-step cost from Python: romflex's Sim against its own Rust step (the binding's cost) and,
when fast_cody is installed, against fast_cody's reduced step on the same rigged cd_fish.

    python python/examples/timing.py [--data ../shared/data/cd_fish] [--steps 240]
"""

import argparse
import pathlib
import time

import numpy as np

import romflex

ap = argparse.ArgumentParser()
here = pathlib.Path(__file__).resolve()
ap.add_argument("--data", default=here.parents[3] / "shared" / "data" / "cd_fish", type=pathlib.Path)
ap.add_argument("--steps", default=240, type=int)
args = ap.parse_args()

import fast_cody as fcd  # the reference, and what carries the rig weights to the mesh
import fast_cd_pyb as fcdp
import igl

V, T = romflex.read_mesh(args.data / "cd_fish.msh")
T = T.astype(np.int32)
Vp, _, Wps, P0, _, _ = fcd.read_rig_from_json(str(args.data / "skeleton_rig.json"))
_, bI, _ = igl.point_mesh_squared_distance(Vp, V, np.arange(len(V)))
W = fcd.diffuse_weights(V, T, Wps, bI, dt=10000)
V, so, to = fcdp.scale_and_center_geometry(V, 1, np.array([[0, 0, 0.0]]))
P0 = P0 * so
P0[:, :, 3] -= to
P = fcd.read_rig_anim_from_json(str(args.data / "swim.json")) * so
P[:, :, :, 3] -= to
Prel = fcd.world2rel(P, P0)
steps = min(args.steps, len(Prel) - 1)

t = time.perf_counter()
sim = romflex.Sim(V, T, youngs=1e4, density=1e3, rig_weights=W, p0=Prel[0], leak_time=1e-3,
                  modes=16, clusters=100)
rf_pre = time.perf_counter() - t
py_s, rust_s = [], []
for s in range(1, steps + 1):
    t = time.perf_counter()
    sim.step(Prel[s])
    py_s.append(time.perf_counter() - t)
    rust_s.append(sim.last_step_s)
overhead = np.median(np.array(py_s) - np.array(rust_s))

J = fcd.lbs_jacobian(V, W)
t = time.perf_counter()
C = fcd.lbs_weight_space_constraint(V, fcd.complementary_constraint_matrix(V, T, J, dt=1e-3))
B, l, _ = fcd.skinning_subspace(V, T, 16, 100, C=C, constraint_enforcement="optimal")
fsim = fcd.fast_cd_sim(V, T, B, l.reshape(-1, 1).astype(np.int32), J, mu=1e4, rho=1e3, h=1e-2)
fc_pre = time.perf_counter() - t
flat = [romflex.fast_cody_pose(p)[:, 0] for p in Prel]
state = fcd.fast_cd_state(np.zeros((B.shape[1], 1)), flat[0][:, None])
fc_s = []
for s in range(1, steps + 1):
    t = time.perf_counter()
    z = fsim.step(flat[s], state).reshape((-1, 1), order="F")
    fc_s.append(time.perf_counter() - t)
    state.update(z, flat[s])

med = lambda a: 1e3 * float(np.median(a))
print(f"cd_fish, 16 modes, 100 clusters, {steps} swim steps (median):")
print(f"  romflex from Python   {med(py_s):.3f} ms/step  (Rust step {med(rust_s):.3f} ms, "
      f"binding {1e6 * overhead:.1f} µs)  precompute {rf_pre:.2f} s")
print(f"  fast_cody             {med(fc_s):.3f} ms/step  precompute {fc_pre:.2f} s")
print(f"  ratio                 {med(py_s) / med(fc_s):.3f}× step, {rf_pre / fc_pre:.3f}× precompute")
