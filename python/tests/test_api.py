"""The Python API on its own: inputs checked with ValueError naming the argument, dtypes and
memory orders accepted, state save/restore bit-identical, both pose layouts the same, and a
reduced run that tracks the full-space reference on a small bar."""

import pickle

import numpy as np
import pytest

import romflex


def bar(cells=(8, 2, 2), size=(1.0, 0.2, 0.2)):
    """A box of tets (6 per cell, consistently oriented) as plain arrays."""
    nx, ny, nz = cells
    xs = [np.linspace(0, s, c + 1) for s, c in zip(size, cells)]
    V = np.array([[x, y, z] for x in xs[0] for y in xs[1] for z in xs[2]], dtype=np.float64)
    idx = lambda i, j, k: (i * (ny + 1) + j) * (nz + 1) + k
    T = []
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                c = [idx(i + a, j + b, k + d) for a in (0, 1) for b in (0, 1) for d in (0, 1)]
                # Kuhn subdivision of the cube (c[0] to c[7]) into 6 tets.
                for p in ([0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]):
                    t = [c[q] for q in p]
                    a, b, cc, d = V[t]
                    if np.dot(np.cross(b - a, cc - a), d - a) < 0:
                        t[0], t[1] = t[1], t[0]
                    T.append(t)
    return V, np.array(T, dtype=np.int64)


def two_bone_weights(V):
    s = np.clip(V[:, 0] / V[:, 0].max(), 0, 1)
    return np.c_[1 - s, s]


def swing(t, b=2):
    """(b, 3, 4) transforms: bone 1 turns about y through the bar's left end."""
    a = 0.4 * np.sin(2 * np.pi * t / 0.5)
    P = np.tile(np.eye(3, 4), (b, 1, 1))
    c, s = np.cos(a), np.sin(a)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    pivot = np.array([0.0, 0.1, 0.1])
    P[1, :, :3] = R
    P[1, :, 3] = pivot - R @ pivot
    return P


def test_bad_inputs_raise_value_errors_naming_the_argument():
    V, T = bar()
    cases = [
        (dict(V=V[:, :2]), "V"),
        (dict(V=V.astype(np.float32)), "V"),
        (dict(T=T.astype(np.float64)), "T"),
        (dict(T=T[:, :3]), "T"),
        (dict(T=np.where(T == 5, len(V), T)), "T"),
        (dict(youngs=np.ones(3)), "youngs"),
        (dict(pinned=np.array([0.5])), "pinned"),
        (dict(rig_weights=np.ones((3, 2))), "rig_weights"),
        (dict(kind="nonsense"), "kind"),
    ]
    nan_v = V.copy()
    nan_v[4, 1] = np.nan
    cases.append((dict(V=nan_v), "V[4, 1]"))
    for change, name in cases:
        args = dict(V=V, T=T, modes=4, clusters=10)
        args.update(change)
        with pytest.raises(ValueError, match=name.replace("[", r"\[").replace("]", r"\]")):
            romflex.Sim(args.pop("V"), args.pop("T"), **args)
    sim = romflex.Sim(V, T, rig_weights=two_bone_weights(V), modes=4, clusters=10)
    with pytest.raises(ValueError, match="p"):
        sim.step(np.zeros((3, 3, 4)))
    with pytest.raises(ValueError, match="forces"):
        sim.step(forces=np.zeros((len(V) - 1, 3)))
    bad = np.zeros((len(V), 3))
    bad[2, 0] = np.inf
    with pytest.raises(ValueError, match=r"forces\[2, 0\]"):
        sim.step(forces=bad)
    plain = romflex.Sim(V, T, modes=4, clusters=10)
    with pytest.raises(ValueError, match="no rig"):
        plain.step(swing(0.1))


def test_dtypes_and_memory_orders_give_identical_results():
    V, T = bar()
    W1, E1 = romflex.skinning_eigenmodes(V, T, 5)
    W2, E2 = romflex.skinning_eigenmodes(np.asfortranarray(V), T.astype(np.int32), 5)
    W3, E3 = romflex.skinning_eigenmodes(V, np.asfortranarray(T.astype(np.int32)), 5)
    assert np.array_equal(E1, E2) and np.array_equal(E1, E3)
    assert np.array_equal(W1, W2) and np.array_equal(W1, W3)


def test_state_round_trips_bit_for_bit_through_pickle_and_reset_restarts():
    V, T = bar()
    for kind in ("skinning", "full"):
        sim = romflex.Sim(V, T, rig_weights=two_bone_weights(V), leak_time=0.01, modes=5,
                          clusters=12, kind=kind)
        first = []
        for s in range(1, 6):
            sim.step(swing(s * 0.01))
            first.append(sim.positions())
        saved = pickle.dumps(sim.state)
        later = []
        for s in range(6, 11):
            sim.step(swing(s * 0.01))
            later.append(sim.positions())
        sim.state = pickle.loads(saved)
        for s, want in zip(range(6, 11), later):
            sim.step(swing(s * 0.01))
            assert np.array_equal(sim.positions(), want), kind
        sim.reset()
        for s, want in zip(range(1, 6), first):
            sim.step(swing(s * 0.01))
            assert np.array_equal(sim.positions(), want), kind


def test_both_pose_layouts_drive_the_rig_identically():
    V, T = bar()
    W = two_bone_weights(V)
    a = romflex.Sim(V, T, rig_weights=W, modes=5, clusters=12)
    b = romflex.Sim(V, T, rig_weights=W, modes=5, clusters=12)
    for s in range(1, 8):
        P = swing(s * 0.01)
        a.step(P)
        b.step(romflex.fast_cody_pose(P))
    assert np.array_equal(a.positions(), b.positions())
    # The rig really moved the body: bone 1's end turned away from rest.
    assert np.abs(a.positions() - V).max() > 0.05


def test_lbs_jacobian_maps_fast_cody_pose_vectors_to_skinned_positions():
    V, T = bar()
    W = two_bone_weights(V)
    P = swing(0.1)
    J = romflex.lbs_jacobian(V, W)
    x = (J @ romflex.fast_cody_pose(P)).reshape(3, -1).T
    # Independent truth: x_i = Σ_k w_ik T_k [X_i; 1].
    Xh = np.c_[V, np.ones(len(V))]
    want = sum(W[:, [k]] * (Xh @ P[k].T) for k in range(2))
    assert np.abs(x - want).max() < 1e-14


def test_reduced_run_tracks_the_full_space_reference():
    V, T = bar((12, 3, 3))
    W = two_bone_weights(V)
    red = romflex.Sim(V, T, youngs=3e3, rig_weights=W, leak_time=0.01, modes=10, clusters=40)
    full = romflex.Sim(V, T, youngs=3e3, rig_weights=W, leak_time=0.01, kind="full")
    err, size = 0.0, 0.0
    for s in range(1, 41):
        P = swing(s * 0.01)
        _, converged = red.step(P)
        assert converged
        full.step(P)
        ur, uf = red.secondary_displacement(), full.secondary_displacement()
        err += np.sum((ur - uf) ** 2)
        size += np.sum(uf ** 2)
    rel = np.sqrt(err / size)
    # Measured 0.60 (10 rig-orthogonal skinning modes, 40 clusters): the rigged-subspace
    # accuracy of issue 14. Above 1 the reduced run would be no closer to full space than no
    # secondary motion at all.
    assert size > 0 and rel < 1.0, rel


def test_per_step_forces_move_the_body_for_that_step_only():
    V, T = bar()
    pins = np.flatnonzero(V[:, 0] == 0.0)
    a = romflex.Sim(V, T, pinned=pins, modes=5, clusters=12)
    b = romflex.Sim(V, T, pinned=pins, modes=5, clusters=12)
    f = np.zeros_like(V)
    f[V[:, 0] == V[:, 0].max(), 2] = -5.0
    a.step(forces=f)
    b.step()
    assert a.positions()[-1, 2] < b.positions()[-1, 2] - 1e-6
    assert np.array_equal(a.positions()[pins], V[pins])


def test_skinning_clusters_keep_within_a_stiffness_band():
    V, T = bar(cells=(10, 2, 2))
    W, E = romflex.skinning_eigenmodes(V, T, 4)
    centroid_x = V[T].mean(axis=1)[:, 0]
    stiffness = np.where(centroid_x < 0.1, 1e9, 1e6)
    blind = romflex.skinning_clusters(V, T, W, E, 8)
    aware = romflex.skinning_clusters(V, T, W, E, 8, stiffness=stiffness)
    mixed = lambda labels: sum(len(set(stiffness[labels == c])) > 1 for c in set(labels))
    assert mixed(aware) == 0
    stiff_clusters = set(aware[stiffness > 1e8])
    assert len(stiff_clusters) >= 1 and stiff_clusters.isdisjoint(aware[stiffness < 1e8])
    # Equal stiffness is the same as none.
    np.testing.assert_array_equal(
        romflex.skinning_clusters(V, T, W, E, 8, stiffness=np.full(len(T), 3.0)), blind
    )
    with pytest.raises(ValueError, match="stiffness"):
        romflex.skinning_clusters(V, T, W, E, 8, stiffness=np.ones(3))
