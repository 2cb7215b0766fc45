from typing import Any

import numpy as np
import numpy.typing as npt

from ._native import (
    HAS_TRAIN as HAS_TRAIN,
    Sim as Sim,
    SurfaceMap as SurfaceMap,
    __version__ as __version__,
    boundary_faces as boundary_faces,
    read_rig as read_rig,
    displacement_modes as displacement_modes,
    lbs_jacobian as lbs_jacobian,
    load_field as load_field,
    read_mesh as read_mesh,
    skinning_clusters as skinning_clusters,
    skinning_eigenmodes as skinning_eigenmodes,
    train as train,
)

def fast_cody_pose(P: Any) -> npt.NDArray[np.float64]: ...
