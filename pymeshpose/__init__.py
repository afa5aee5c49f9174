"""pymeshpose: 6D object pose from a single RGB image by pose-conditioned mesh reconstruction.

Conventions (BOP toolkit): millimetres; a pose (R, t) maps model to camera, x_cam = R @ x_model + t;
pixel coordinates (u, v) as in OpenCV: u = fx x / z + cx, v = fy y / z + cy, u right, v down, and
the pixel in row i, column j has its centre at (u, v) = (j, i); K is the 3x3 pinhole intrinsic matrix.
"""

import torch  # noqa: F401  (loads torch's libgomp first, so the core shares its OpenMP runtime)

try:
    from pymeshpose import _core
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

__version__ = "0.1.0"

from pymeshpose.inference import Pose, PoseEstimator  # noqa: E402  (needs _core loaded first)


def set_num_threads(n: int) -> None:
    """Sets the number of threads of both torch and the native core.

    Args:
        n: number of threads, >= 1.
    """
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValueError(f"n: expected an integer >= 1, got {n!r}")
    torch.set_num_threads(n)
    _core.set_num_threads(n)


def get_num_threads() -> int:
    """Returns the number of threads the native core uses."""
    return _core.get_num_threads()


def empty_cache() -> None:
    """Frees the work buffers that the native core keeps between calls.

    Kernels such as :func:`pymeshpose.ops.cheb_conv` need scratch memory of a few MB during a call; the
    core keeps up to 64 MB of it for the next call, because a fresh buffer costs a page fault for each
    of its 4 KB pages every call (a 64 -> 3 ``cheb_conv`` forward at B=8, V=2562: 3.7-3.9 ms with fresh
    buffers, 2.7 ms with cached ones). This returns that memory to the system, like
    ``torch.cuda.empty_cache()``; the next call allocates afresh.
    Buffers in use by a running call are not affected.
    """
    _core.empty_scratch_cache()


__all__ = ["set_num_threads", "get_num_threads", "empty_cache", "__version__"]
__all__ += ["Pose", "PoseEstimator"]
