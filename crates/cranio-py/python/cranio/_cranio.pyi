"""Type stubs of the cranio extension module (``cranio._cranio``)."""

import os
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt
from typing_extensions import TypedDict, Unpack

__version__: str

Vertices = npt.NDArray[np.float64]
Faces = npt.NDArray[np.int64]
PathLike = Union[str, "os.PathLike[str]"]
ArrayLike = npt.ArrayLike
# A path, a (vertices, faces) pair, a trimesh.Trimesh (anything with .vertices and .faces) or
# (N, 3) vertices (a point cloud).
MeshLike = Union[PathLike, Tuple[ArrayLike, ArrayLike], Any]
LandmarksLike = Union[PathLike, Mapping[str, ArrayLike]]
class FitOptions(TypedDict, total=False):
    """Keyword options of Model.skull_from_face / face_from_skull (None: the library's default)."""

    linear: bool
    regularization: Optional[float]
    scale: str  # "free", "units" or "initial"
    landmarks: Optional[LandmarksLike]
    model_landmarks: Optional[LandmarksLike]
    max_iterations: Optional[int]
    relative_tolerance: Optional[float]
    step_tolerance_mm: Optional[float]
    max_scan_points: Optional[int]
    masks: Optional[List[str]]
    coarse: bool
    # The Laplace posterior (Fit.uncertainty; not calibrated, docs/decisions.md D21).
    uncertainty: bool
    samples: int  # posterior draws of the estimate (implies uncertainty)
    seed: int
    progress: Optional[Callable[[Dict[str, Any]], None]]

Pose = Dict[str, Any]  # {"scale": float, "rotation": (3, 3), "translation": (3,), "matrix": (4, 4)}

class Model:
    """A model bundle: the multilinear model (Eq. 5), the linear model (Eq. 9) when present."""

    @staticmethod
    def load(path: PathLike) -> "Model": ...
    def save(self, path: PathLike) -> None: ...
    @property
    def n_skin(self) -> int: ...
    @property
    def n_skull(self) -> int: ...
    @property
    def r_skull(self) -> int: ...
    @property
    def r_fstt(self) -> int: ...
    @property
    def skull_coordinates(self) -> int: ...
    @property
    def fstt_coordinates(self) -> int: ...
    @property
    def has_linear(self) -> bool: ...
    @property
    def skin_faces(self) -> Faces: ...
    @property
    def skull_faces(self) -> Faces: ...
    @property
    def masks(self) -> Dict[str, npt.NDArray[np.int64]]: ...
    @property
    def metadata(self) -> Dict[str, Any]: ...
    @property
    def mean(self) -> Tuple[Vertices, Vertices]: ...
    def weights_skull(self, skull_sigma: Sequence[float]) -> npt.NDArray[np.float64]: ...
    def weights_fstt(self, fstt_sigma: Sequence[float]) -> npt.NDArray[np.float64]: ...
    def instance(
        self,
        skull_sigma: Sequence[float] = (),
        fstt_sigma: Sequence[float] = (),
        *,
        w_skull: Optional[Sequence[float]] = None,
        w_fstt: Optional[Sequence[float]] = None,
    ) -> Tuple[Vertices, Vertices]:
        """Eq. 5: (skin_vertices, skull_vertices), float64, template frame (mm)."""
    def skull_from_face(
        self, scan: MeshLike, faces: Optional[ArrayLike] = None, **options: Unpack[FitOptions]
    ) -> "Fit": ...
    def face_from_skull(
        self, scan: MeshLike, faces: Optional[ArrayLike] = None, **options: Unpack[FitOptions]
    ) -> "Fit": ...
    def cephalometry(
        self,
        skull: Union[ArrayLike, Tuple[ArrayLike, ArrayLike]],
        skin: Optional[Union[ArrayLike, Tuple[ArrayLike, ArrayLike]]] = None,
        *,
        mm_per_unit: float = 1.0,
    ) -> Dict[str, Any]: ...

class Fit:
    """The outcome of a fit (§5.3), in the scan's frame."""

    skull: Tuple[Vertices, Faces]
    skin: Tuple[Vertices, Faces]
    kind: str  # "multilinear" or "linear"
    weights: Dict[str, npt.NDArray[np.float64]]  # w_skull, w_fstt (or w)
    coordinates: Dict[str, npt.NDArray[np.float64]]  # c_skull, c_fstt (or c), σ units
    pose: Pose  # scan_from_model
    energies: npt.NDArray[np.float64]
    rms_mm: float
    iterations: int
    coarse_iterations: int
    seconds: float
    # With uncertainty=True or samples=N: {"skull_sigma_mm": (n_skull,), "skin_sigma_mm":
    # (n_skin,), "noise_sigma_mm", "calibrated": False, "fstt_from_prior", "pairs", "columns",
    # "covariance": (k, k), "samples": (N, n, 3) or None, "samples_of": "skull" | "skin"}.
    # Not calibrated (docs/decisions.md D21): not a confidence band.
    uncertainty: Optional[Dict[str, Any]]
    def skin_at(self, fstt_sigma: Sequence[float]) -> Vertices: ...

def read_mesh(path: PathLike) -> Tuple[Vertices, Faces]: ...
def write_mesh(path: PathLike, vertices: MeshLike, faces: Optional[ArrayLike] = None) -> None: ...
def read_landmarks(path: PathLike) -> Dict[str, npt.NDArray[np.float64]]: ...
def write_landmarks(path: PathLike, landmarks: LandmarksLike) -> None: ...
def compare(
    reference: MeshLike, estimate: MeshLike, mask: Optional[ArrayLike] = None
) -> Dict[str, Any]: ...
def register(
    template: MeshLike,
    scan: MeshLike,
    *,
    landmarks: Optional[LandmarksLike] = None,
    template_landmarks: Optional[LandmarksLike] = None,
    exclude: Optional[ArrayLike] = None,
    similarity_only: bool = False,
    no_affine: bool = False,
    reach: Optional[float] = None,
    first_step_iterations: Optional[int] = None,
    normal_offset: int = 0,
    progress: Optional[Callable[[Dict[str, Any]], None]] = None,
) -> Dict[str, Any]: ...
def extract(
    ct_path: PathLike,
    *,
    skin_hu: float = -300.0,
    bone_hu: float = 300.0,
    crop_z: Optional[Tuple[float, float]] = None,
    outer_only: bool = False,
    smooth: int = 0,
    progress: Optional[Callable[[str], None]] = None,
) -> Dict[str, Any]: ...
def phantom(
    out: PathLike,
    *,
    subjects: int = 40,
    seed: int = 1,
    noise: Optional[float] = None,
    coarse: bool = False,
    progress: Optional[Callable[[int, int], None]] = None,
) -> Dict[str, Any]: ...
def build(
    dataset: PathLike,
    out: Optional[PathLike] = None,
    *,
    skull_modes: Optional[int] = None,
    fstt_modes: Optional[int] = None,
    sigma: float = 2.0,
    quick: bool = False,
    train_split: bool = False,
    work_dir: Optional[PathLike] = None,
    progress: Optional[Callable[[str, int, int], None]] = None,
) -> Tuple[Model, Dict[str, Any]]: ...
def evaluate(
    dataset: PathLike,
    *,
    folds: int = 5,
    quick: bool = False,
    work_dir: Optional[PathLike] = None,
    progress: Optional[Callable[[int, int, str, int, int], None]] = None,
) -> Dict[str, Any]:
    """K-fold cross-validation, as `cranio evaluate --json`."""
def synthetic_model(
    skin: MeshLike, skull: MeshLike, *, k_skull: int = 3, k_fstt: int = 2, seed: int = 1
) -> Model: ...
def random_core_model(
    skin: MeshLike, skull: MeshLike, r_skull: int, r_fstt: int, *, seed: int = 1
) -> Model: ...
