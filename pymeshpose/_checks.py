"""Validation of user input shared by every public function.

Each check raises TypeError (wrong type or dtype) or ValueError (wrong shape, values, device) with a
message naming the argument, the expected and the actual value, e.g.
``ValueError("R: expected shape (B, 3, 3), got (3, 4)")``.
"""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np
import torch

FLOAT_DTYPES = (torch.float32, torch.float64)


def _fmt_shape(shape: Sequence) -> str:
    items = [str(d) for d in shape]
    return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"


def check_tensor(
    x,
    name: str,
    shape: Sequence[int | str | None] | None = None,
    dtypes: Sequence[torch.dtype] | None = FLOAT_DTYPES,
    finite: bool = False,
) -> torch.Tensor:
    """Checks that ``x`` is a tensor of an allowed dtype and a given shape; returns it.

    Args:
        x: the value to check.
        name: the argument's name, used in the error message.
        shape: expected shape; an int entry must match exactly, a str or None entry matches any size
            (a str names the dimension in the message, e.g. ``("B", "N", 3)``).
        dtypes: the allowed dtypes, None for any.
        finite: also require every value to be finite (no NaN or inf).
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if dtypes is not None and x.dtype not in dtypes:
        allowed = " or ".join(str(d).replace("torch.", "") for d in dtypes)
        raise TypeError(f"{name}: expected dtype {allowed}, got {str(x.dtype).replace('torch.', '')}")
    if shape is not None:
        ok = x.dim() == len(shape) and all(not isinstance(s, int) or x.shape[i] == s for i, s in enumerate(shape))
        if not ok:
            expected = _fmt_shape(["*" if s is None else s for s in shape])
            raise ValueError(f"{name}: expected shape {expected}, got {_fmt_shape(tuple(x.shape))}")
    if finite and x.is_floating_point() and x.numel() and not _all_finite(x):
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return x


def _all_finite(x: torch.Tensor) -> bool:
    # numpy on CPU float32/64 tensors (a shared view, no copy): ~9 us against ~40 us for
    # torch.isfinite(x).all(), whose per-op cost dominates for the small tensors checked here
    if x.device.type == "cpu" and x.dtype in FLOAT_DTYPES:
        return bool(np.isfinite(x.numpy(force=True)).all())
    return bool(torch.isfinite(x).all())


def check_same(reference: torch.Tensor, ref_name: str, **others: torch.Tensor) -> None:
    """Checks that every tensor in ``others`` has the dtype and device of ``reference``."""
    for name, t in others.items():
        if t is None:
            continue
        if t.dtype != reference.dtype:
            raise TypeError(
                f"{name}: expected dtype {str(reference.dtype).replace('torch.', '')} (that of {ref_name}), "
                f"got {str(t.dtype).replace('torch.', '')}"
            )
        if t.device != reference.device:
            raise ValueError(f"{name}: expected device {reference.device} (that of {ref_name}), got {t.device}")


def as_sparse_csr(a, name: str) -> torch.Tensor:
    """``a`` as a 2-D ``torch.sparse_csr`` tensor (a sparse COO one is converted).

    Raises TypeError naming ``name`` for anything but a sparse CSR/COO tensor, ValueError for one
    that is not 2-D.
    """
    if not isinstance(a, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.sparse_csr_tensor, got {type(a).__name__}")
    if a.layout == torch.sparse_coo:
        a = a.coalesce().to_sparse_csr()
    if a.layout != torch.sparse_csr:
        raise TypeError(f"{name}: expected layout torch.sparse_csr (or sparse_coo), got {a.layout}")
    if a.dim() != 2:
        raise ValueError(f"{name}: expected a 2-D sparse matrix, got shape {tuple(a.shape)}")
    return a


def batched(x: torch.Tensor, ndim: int) -> tuple[torch.Tensor, bool]:
    """Adds a leading batch dimension when ``x`` has ``ndim - 1`` dimensions.

    Returns the batched tensor and whether a dimension was added (to squeeze results back).
    """
    if x.dim() == ndim - 1:
        return x.unsqueeze(0), True
    return x, False


def physical_memory() -> int | None:
    """The machine's physical memory in bytes, None where the OS does not say."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def check_memory(nbytes: int, name: str, what: str) -> None:
    """Raises ValueError naming ``name`` when ``what`` would need more than the physical memory.

    For sizes given as numbers (not as arrays that already exist): Linux hands out memory lazily,
    so an oversized request succeeds and the OOM killer ends the process once the pages are written.
    """
    total = physical_memory()
    if total is not None and nbytes > total:
        raise ValueError(
            f"{name}: {what} would need {nbytes / 2**30:.1f} GiB, more than this machine's "
            f"{total / 2**30:.1f} GiB of memory"
        )


def check_pair(value, name: str, low: float = -np.inf, high: float = np.inf) -> tuple[float, float]:
    """A (low, high) range of numbers with ``low <= low_value <= high_value <= high``, as floats.

    Raises:
        TypeError: not a pair of numbers. ValueError: out of order or out of bounds (names ``name``).
    """
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a (low, high) pair of numbers, got {value!r}") from None
    if not (low <= lo <= hi <= high):
        raise ValueError(f"{name}: expected {low} <= low <= high <= {high}, got ({lo}, {hi})")
    return lo, hi


def check_rgb_image(image) -> np.ndarray:
    """An (H, W, 3) uint8 RGB numpy array, as it is; TypeError or ValueError naming ``image`` otherwise."""
    if isinstance(image, torch.Tensor) or not isinstance(image, np.ndarray):
        raise TypeError(f"image: expected an (H, W, 3) uint8 RGB numpy array, got {type(image).__name__}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"image: expected shape (H, W, 3) (RGB), got {image.shape}")
    if image.dtype != np.uint8:
        raise TypeError(f"image: expected dtype uint8 (RGB in [0, 255]), got {image.dtype}")
    return image


def check_pinhole(K, batched: bool = False) -> np.ndarray:
    """Pinhole intrinsics as float64 numpy, from a numpy array, a tensor or nested lists: the one rule
    of the package (the C++ core checks the same): finite, last row (0, 0, 1) within 1e-6, and
    invertible, ``|det K| > 1e-12 s^2`` with ``s`` the largest ``|K[:2, :2]|`` entry (a relative
    bound, so that K in pixels of any resolution passes). ValueError naming ``K`` otherwise.

    Args:
        K: (3, 3), or (P, 3, 3) when ``batched``.
        batched: accept (P, 3, 3) (messages then name the first bad matrix's index).
    """
    k = np.asarray(K.detach().cpu() if isinstance(K, torch.Tensor) else K, dtype=np.float64)
    if k.shape != (3, 3) and not (batched and k.ndim == 3 and k.shape[1:] == (3, 3)):
        want = "(3, 3) or (P, 3, 3)" if batched else "(3, 3)"
        raise ValueError(f"K: expected a {want} intrinsic matrix, got shape {k.shape}")
    kb = k.reshape(-1, 3, 3)
    where = (lambda i: f" for pose {i}") if batched and k.ndim == 3 else (lambda i: "")
    finite = np.isfinite(kb).all(axis=(1, 2))
    if not finite.all():
        raise ValueError(f"K: expected finite values, got NaN or inf{where(int(np.argmin(finite)))}")
    last = kb[:, 2]
    bad = np.flatnonzero((np.abs(last - [0.0, 0.0, 1.0]) > 1e-6).any(axis=1))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"K: expected a pinhole matrix with last row (0, 0, 1), got {last[i].tolist()}{where(i)}")
    det = np.abs(np.linalg.det(kb))
    scale = np.abs(kb[:, :2, :2]).max(axis=(1, 2))
    bad = np.flatnonzero(~(det > 1e-12 * scale**2))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"K: expected an invertible matrix (fx, fy != 0), got det(K) = {det[i]:g}{where(i)}")
    return k
