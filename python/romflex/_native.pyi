"""Type stubs of romflex's native module (pyo3)."""

from os import PathLike
from typing import Any, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = Union[npt.NDArray[np.int32], npt.NDArray[np.int64]]
PerTet = Union[float, FloatArray]

__version__: str
HAS_TRAIN: bool

def train(config: Union[str, PathLike[str]], *, resume: bool = False) -> dict[str, Any]:
    """Trains a neural field from a `romflex train` config (needs the `train` feature)."""

def load_field(
    path: Union[str, PathLike[str]],
    V: FloatArray,
    T: IntArray,
    *,
    density: Optional[PerTet] = None,
    pinned: Optional[IntArray] = None,
) -> FloatArray:
    """A trained field's mass-orthonormal basis on the mesh (3n × k)."""

def read_mesh(path: Union[str, PathLike[str]]) -> Tuple[FloatArray, npt.NDArray[np.int64]]:
    """Reads a tet mesh file (.msh, .mesh, .node/.ele, .vtu): (V n×3, T m×4), as stored."""

def read_rig(path: Union[str, PathLike[str]]) -> dict[str, Any]:
    """A fast_cody rig JSON: {"V": s×3, "F": f×3, "W": s×b, "p0": b×3×4}, file units."""

def boundary_faces(V: FloatArray, T: IntArray) -> npt.NDArray[np.int64]:
    """Outward-oriented boundary triangles of the tet mesh."""

class SurfaceMap:
    """Points embedded in a tet mesh, moved with their tets (a render surface)."""

    def __init__(self, V: FloatArray, T: IntArray, points: FloatArray) -> None: ...
    def apply(self, X: FloatArray) -> FloatArray:
        """Positions of the points (s × 3) for mesh positions X (n × 3)."""
    @property
    def outside(self) -> int: ...

def skinning_eigenmodes(
    V: FloatArray,
    T: IntArray,
    m: int,
    *,
    youngs: Optional[PerTet] = None,
    poisson: Optional[PerTet] = None,
    density: Optional[PerTet] = None,
    pinned: Optional[IntArray] = None,
    rig_weights: Optional[FloatArray] = None,
    leak_time: Optional[float] = None,
    mass: str = "lumped",
    cache_dir: Optional[Union[str, PathLike[str]]] = None,
) -> Tuple[FloatArray, FloatArray]:
    """Skinning eigenmodes H_w W = M_w W Λ: (W n×m, eigenvalues m). Rig-orthogonal with
    rig_weights (momentum leak D from leak_time). Defaults E = 1, ν = 0, ρ = 1; H_w = (4μ + λ) L,
    so youngs = 0.5 gives fast_cody's laplacian_eigenmodes operator."""

def displacement_modes(
    V: FloatArray,
    T: IntArray,
    m: int,
    *,
    youngs: Optional[PerTet] = None,
    poisson: Optional[PerTet] = None,
    density: Optional[PerTet] = None,
    pinned: Optional[IntArray] = None,
    mass: str = "lumped",
    cache_dir: Optional[Union[str, PathLike[str]]] = None,
) -> Tuple[FloatArray, FloatArray]:
    """Displacement modes K U = M U Λ: (U 3n×m interleaved xyz, eigenvalues m)."""

def skinning_clusters(
    V: FloatArray,
    T: IntArray,
    W: FloatArray,
    E: FloatArray,
    k: int,
    *,
    seed: int = 0,
    stiffness: Optional[FloatArray] = None,
) -> npt.NDArray[np.int64]:
    """k-means clusters of the tets on W / E² (fast_cody's features): one label per tet.
    With ``stiffness`` (one value per tet), no cluster spans materials more than 10× apart."""

def lbs_jacobian(V: FloatArray, W: FloatArray) -> FloatArray:
    """The LBS Jacobian (3n × 12b) in fast_cody's layout (x rows, then y, then z)."""

class Sim:
    """A body stepped frame by frame: reduced ("skinning", "displacement", "neural") or
    "full". With rig_weights, complementary dynamics on a rig driven by step(p)."""

    def __init__(
        self,
        V: FloatArray,
        T: IntArray,
        *,
        youngs: Optional[PerTet] = None,
        poisson: Optional[PerTet] = None,
        density: Optional[PerTet] = None,
        pinned: Optional[IntArray] = None,
        rig_weights: Optional[FloatArray] = None,
        p0: Optional[FloatArray] = None,
        leak_time: Optional[float] = None,
        kind: str = "skinning",
        modes: int = 16,
        clusters: int = 100,
        dt: float = 0.01,
        gravity: Tuple[float, float, float] = (0.0, 0.0, 0.0),
        max_iters: int = 30,
        tol: float = 1e-8,
        seed: int = 0,
        cache_dir: Optional[Union[str, PathLike[str]]] = None,
        model: Optional[Union[str, PathLike[str]]] = None,
    ) -> None: ...
    def step(
        self, p: Optional[FloatArray] = None, forces: Optional[FloatArray] = None
    ) -> Tuple[int, bool]:
        """One step; p: (b, 3, 4) rig transforms relative to rest (or fast_cody's flat 12b);
        forces: n × 3 for this step. Returns (iterations, converged)."""
    def positions(self) -> FloatArray: ...
    def velocities(self) -> FloatArray: ...
    def secondary_displacement(self) -> FloatArray: ...
    def set_coordinates(self, z: FloatArray, zdot: FloatArray) -> None: ...
    def reset(self) -> None: ...
    @property
    def z(self) -> Optional[FloatArray]: ...
    @property
    def time(self) -> float: ...
    @property
    def dim(self) -> int: ...
    @property
    def num_clusters(self) -> int: ...
    @property
    def precompute_s(self) -> float: ...
    @property
    def last_step_s(self) -> float:
        """Seconds the last step spent in Rust (the rest of a Python-timed step is binding cost)."""
    @property
    def kind(self) -> str: ...
    @property
    def state(self) -> dict[str, Any]: ...
    @state.setter
    def state(self, value: dict[str, Any]) -> None: ...
