"""romflex: fast, accurate reduced-order elastodynamics from numpy.

Skinning eigenmodes, complementary dynamics on a live rig, and the full-space reference,
driven frame by frame:

    import romflex
    V, T = romflex.read_mesh("cd_fish.msh")
    sim = romflex.Sim(V, T, rig_weights=W, leak_time=1e-3, modes=16, clusters=100)
    for P in poses:                       # (bones, 3, 4) transforms relative to rest
        sim.step(P)
        x = sim.positions()               # (n, 3)

Names and meanings follow fast_cody where it has them (``skinning_eigenmodes`` ~
``laplacian_eigenmodes``, ``skinning_clusters``, ``lbs_jacobian``); see each docstring for
where the conventions differ.
"""

from ._native import (
    HAS_TRAIN,
    Sim,
    SurfaceMap,
    __version__,
    boundary_faces,
    displacement_modes,
    lbs_jacobian,
    load_field,
    read_mesh,
    read_rig,
    skinning_clusters,
    skinning_eigenmodes,
    train,
)

__all__ = [
    "HAS_TRAIN",
    "Sim",
    "SurfaceMap",
    "__version__",
    "boundary_faces",
    "read_rig",
    "displacement_modes",
    "lbs_jacobian",
    "load_field",
    "read_mesh",
    "skinning_clusters",
    "skinning_eigenmodes",
    "train",
    "fast_cody_pose",
]


def fast_cody_pose(P):
    """fast_cody's flat rig vector (12b, column) for (b, 3, 4) transforms, as its apps
    build it from ``world2rel``: p[4b*r + 4k + c] = P[k, r, c]."""
    import numpy as np

    P = np.asarray(P, dtype=np.float64)
    b = P.shape[0]
    return np.transpose(P, (1, 0, 2)).reshape(12 * b, 1)
