"""romflex against the real fast_cody (PyPI fast-cody 0.0.8) on cd_fish: the same skinning
eigenvalues for the same operator (plain and rig-orthogonal), and a Sim driven frame by frame
with the swim poses moving like fast_cody's reduced simulation, at a fraction of its cost.

Model differences, documented in the README: fast_cody's ARAP is ½μ‖F − R‖² (its μ = 1e4 is
romflex's E = 1e4 at ν = 0), its Laplacian eigenproblem adds 1e-8·M (so its eigenvalues are
1e-8 higher), its clusters come from scikit-learn's k-means (romflex's are volume-weighted and
connected), and its positions are x = J p where romflex adds the rig displacement J(p − I) to the
rest shape (the same where the weights sum to 1; here they do to 2.5 %)."""

import time

import numpy as np
import pytest

import romflex

from conftest import SHARED, need, required

try:
    import fast_cody as fcd
    import fast_cd_pyb as fcdp
    import igl
except ImportError:  # pragma: no cover - CI installs it
    if required():
        raise
    pytest.skip("fast_cody is not installed", allow_module_level=True)


@pytest.fixture(scope="module")
def fish():
    """cd_fish as fast_cody's rig app prepares it: weights diffused from the rig surface, the
    mesh at unit height and centred, the swim as transforms relative to rest."""
    d = need(SHARED / "cd_fish")
    V, T = romflex.read_mesh(d / "cd_fish.msh")
    T = T.astype(np.int32)
    Vp, _, Wps, P0, _, _ = fcd.read_rig_from_json(str(d / "skeleton_rig.json"))
    _, bI, _ = igl.point_mesh_squared_distance(Vp, V, np.arange(V.shape[0]))
    W = fcd.diffuse_weights(V, T, Wps, bI, dt=10000)
    V, so, to = fcdp.scale_and_center_geometry(V, 1, np.array([[0, 0, 0.0]]))
    P0 = P0 * so
    P0[:, :, 3] -= to
    P = fcd.read_rig_anim_from_json(str(d / "swim.json")) * so
    P[:, :, :, 3] -= to
    return dict(V=V, T=T, W=W, Prel=fcd.world2rel(P, P0))


def test_skinning_eigenvalues_agree_with_laplacian_eigenmodes(fish):
    V, T, W = fish["V"], fish["T"], fish["W"]
    m = 16
    _, E = fcd.laplacian_eigenmodes(V, T, m)
    _, Er = romflex.skinning_eigenmodes(V, T, m, youngs=0.5)
    E = np.sort(np.real(E.ravel())) - 1e-8
    # Measured 3.6e-14 (the constant mode excluded: 0 in both).
    assert np.max(np.abs(E[1:] - Er[1:]) / Er[1:]) < 2e-13
    J = fcd.lbs_jacobian(V, W)
    C = fcd.lbs_weight_space_constraint(V, fcd.complementary_constraint_matrix(V, T, J, dt=1e-3))
    _, Ec = fcd.laplacian_eigenmodes(V, T, m, J=C, constraint_enforcement="optimal")
    _, Erc = romflex.skinning_eigenmodes(V, T, m, youngs=0.5, rig_weights=W, leak_time=1e-3)
    Ec = np.sort(np.real(Ec.ravel())) - 1e-8
    # Rig-orthogonal (with the momentum leak): measured 3.6e-11.
    assert np.max(np.abs(Ec - Erc) / Erc) < 2e-10
    # And romflex's Jacobian is fast_cody's.
    assert np.abs(romflex.lbs_jacobian(V, W) - J).max() < 1e-14


def test_sim_driven_by_the_swim_moves_like_fast_cody(fish):
    V, T, W, Prel = fish["V"], fish["T"], fish["W"], fish["Prel"]
    n, b, steps = len(V), W.shape[1], 240
    flat = [romflex.fast_cody_pose(P) for P in Prel]
    t0 = time.perf_counter()
    J = fcd.lbs_jacobian(V, W)
    C = fcd.lbs_weight_space_constraint(V, fcd.complementary_constraint_matrix(V, T, J, dt=1e-3))
    B, l, _ = fcd.skinning_subspace(V, T, 16, 100, C=C, constraint_enforcement="optimal")
    sim = fcd.fast_cd_sim(V, T, B, l.reshape(-1, 1).astype(np.int32), J, mu=1e4, rho=1e3, h=1e-2)
    fc_pre = time.perf_counter() - t0
    state = fcd.fast_cd_state(np.zeros((B.shape[1], 1)), flat[0])
    u_fc, fc_steps = [], []
    for s in range(1, steps + 1):
        t = time.perf_counter()
        z = sim.step(flat[s][:, 0], state).reshape((-1, 1), order="F")
        fc_steps.append(time.perf_counter() - t)
        state.update(z, flat[s][:, 0])
        u_fc.append((B @ z).reshape(3, n).T)

    t0 = time.perf_counter()
    ours = romflex.Sim(V, T, youngs=1e4, density=1e3, rig_weights=W, p0=Prel[0], leak_time=1e-3,
                       modes=16, clusters=100)
    rf_pre = time.perf_counter() - t0
    u_rf, rf_steps = [], []
    for s in range(1, steps + 1):
        t = time.perf_counter()
        _, converged = ours.step(Prel[s])
        rf_steps.append(time.perf_counter() - t)
        assert converged, s
        u_rf.append(ours.secondary_displacement())
    u_fc, u_rf = np.array(u_fc), np.array(u_rf)
    rel = np.linalg.norm(u_rf - u_fc) / np.linalg.norm(u_fc)
    ratio = np.linalg.norm(u_rf) / np.linalg.norm(u_fc)
    print(f"fast_cody precompute {fc_pre:.2f} s, step {1e3 * np.median(fc_steps):.3f} ms; "
          f"romflex {rf_pre:.2f} s, {1e3 * np.median(rf_steps):.3f} ms; "
          f"trajectory difference {rel:.3f}, amplitude ratio {ratio:.3f}")
    # Measured 0.30 and 1.05 over the 240 steps (both are 0.74–0.77 from romflex's full-space
    # run: the same method, the same accuracy).
    assert rel < 0.6
    assert 0.85 < ratio < 1.2
    # Speed is the benchmark's to report (python/examples/timing.py, numbers in the README),
    # not a timed test's: on a loaded machine the ratios move.
