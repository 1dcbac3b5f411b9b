"""cranio — bidirectional craniofacial reconstruction (skull from face, face from skull).

Python bindings of the cranio Rust library (Achenbach et al., VCBM 2018): a multilinear model
of skull shape × facial soft-tissue thickness (FSTT), fitted to a face scan to estimate the
skull, or to a skull to estimate plausible faces.

    import cranio
    model = cranio.Model.load("model.cranio")
    skin, skull = model.instance([1.0], [-0.5])          # Eq. 5 at σ coordinates
    fit = model.skull_from_face(vertices, faces)         # or a trimesh.Trimesh, or a path
    skull_vertices, skull_faces = fit.skull

Arrays: float32 or float64 vertices, int32 or int64 faces, any strides; outputs are float64
(faces int64). Meshes are accepted as ``(vertices, faces)`` pairs, ``trimesh.Trimesh`` objects
or file paths. Errors are ``ValueError`` (bad data or argument) or ``OSError`` (a file that
cannot be read or written), with the library's one-line message naming the file or argument.
Long work releases the GIL; Ctrl-C during a fit, registration, extraction, build or evaluation
cancels it and raises ``KeyboardInterrupt`` once the work has stopped (no thread is left
running).
"""

from ._cranio import (
    Fit,
    Model,
    __version__,
    build,
    compare,
    evaluate,
    extract,
    phantom,
    read_landmarks,
    read_mesh,
    register,
    write_landmarks,
    write_mesh,
)
from . import testing

__all__ = [
    "Fit",
    "Model",
    "__version__",
    "build",
    "compare",
    "evaluate",
    "extract",
    "phantom",
    "read_landmarks",
    "read_mesh",
    "register",
    "testing",
    "write_landmarks",
    "write_mesh",
]
