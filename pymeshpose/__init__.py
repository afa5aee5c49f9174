"""pymeshpose: 6D object pose from a single RGB image by pose-conditioned mesh reconstruction.

Conventions (BOP toolkit): millimetres; a pose (R, t) maps model to camera, x_cam = R @ x_model + t;
pixel coordinates (u, v) as in OpenCV: u = fx x / z + cx, v = fy y / z + cy, u right, v down, and
the pixel in row i, column j has its centre at (u, v) = (j, i); K is the 3x3 pinhole intrinsic matrix.
"""

import torch  # noqa: F401  (loads torch's libgomp first, so the core shares its OpenMP runtime)

try:
    from pymeshpose import _core  # noqa: F401  (the core loads here, or the error below says why)
except ImportError as error:  # a source checkout without a built core shadows the installed package
    from pathlib import Path as _Path

    _here = _Path(__file__).resolve().parent
    if not any(_here.glob("_core*")):
        raise ImportError(
            f"pymeshpose's native core is not built in {_here}: this is a source tree that shadows the "
            "installed package. Run from another directory, or build the core in place "
            "(cmake -S . -B build/dev -G Ninja && cmake --build build/dev)"
        ) from error
    raise

from pymeshpose._runtime import __version__, empty_cache, get_num_threads, set_num_threads  # noqa: E402

#: The API the root gives, loaded when first used (so that ``import pymeshpose`` stays light).
_LAZY = {
    "Pose": "pymeshpose.inference",
    "PoseEstimator": "pymeshpose.inference",
    "PoseTracker": "pymeshpose.tracking",
    "TrackedFrame": "pymeshpose.tracking",
}

#: The subpackages, imported when first used as ``pymeshpose.<name>``.
_SUBMODULES = (
    "cli",
    "data",
    "eval",
    "geometry",
    "graph",
    "inference",
    "metrics",
    "models",
    "nn",
    "ops",
    "render",
    "tracking",
    "train",
)

__all__ = ["set_num_threads", "get_num_threads", "empty_cache", "__version__", *_LAZY]


def __getattr__(name: str):
    import importlib

    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"pymeshpose.{name}")
    else:
        raise AttributeError(f"module 'pymeshpose' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_SUBMODULES))
