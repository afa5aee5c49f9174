"""The package's runtime settings: thread counts of torch and the native core, the core's buffers,
and the version (the package root re-exports them)."""

from __future__ import annotations

import torch

from pymeshpose import _core

__all__ = ["__version__", "empty_cache", "get_num_threads", "set_num_threads"]

#: The package version (pyproject.toml's).
__version__ = "0.1.0"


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
    of its 4 KB pages every call (a noticeable share of a small ``cheb_conv`` forward's time). This
    returns that memory to the system, like ``torch.cuda.empty_cache()``; the next call allocates
    afresh.
    Buffers in use by a running call are not affected.
    """
    _core.empty_scratch_cache()
