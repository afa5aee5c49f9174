"""Checks of BOP file contents shared by the readers (messages name the file and the element)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from pymeshpose.geometry.rotations import orthonormalize as _orthonormalize

_RGB_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
_GT_INFO_FIELDS = ("bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib", "visib_fract")
_MODELS_INFO_NUMBERS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


# ----------------------------------------------------------------------------------------------
# Validation helpers (messages: "<file>: <where>: '<field>' expected ..., got ...")
# ----------------------------------------------------------------------------------------------


def _err(path, where: str, message: str) -> ValueError:
    return ValueError(f"{path}: {where + ': ' if where else ''}{message}")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _numbers(value, n: int, path, where: str, name: str, integer: bool = False) -> np.ndarray:
    """Validates a JSON list of ``n`` finite numbers (integers if ``integer``); returns float64/int64."""
    kind = "integers" if integer else "numbers"
    if not isinstance(value, (list, tuple)):
        raise _err(path, where, f"'{name}' expected a list of {n} {kind}, got {type(value).__name__}")
    if len(value) != n:
        raise _err(path, where, f"'{name}' expected {n} {kind}, got {len(value)}")
    for k, x in enumerate(value):
        ok = (isinstance(x, int) or (isinstance(x, float) and x.is_integer())) if integer else _is_number(x)
        if not ok or isinstance(x, bool) or not math.isfinite(x):
            raise _err(path, where, f"'{name}' expected {kind}, got {x!r} at position {k}")
    return np.array(value, dtype=np.int64 if integer else np.float64)


def _number(value, path, where: str, name: str, integer: bool = False) -> float | int:
    if integer:
        if not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())) or isinstance(value, bool):
            raise _err(path, where, f"'{name}' expected an integer, got {value!r}")
        return int(value)
    if not _is_number(value) or not math.isfinite(value):
        raise _err(path, where, f"'{name}' expected a finite number, got {value!r}")
    return float(value)


def _field(entry: dict, name: str, path, where: str):
    if not isinstance(entry, dict):
        raise _err(path, where, f"expected an object, got {type(entry).__name__}")
    if name not in entry:
        raise _err(path, where, f"missing field '{name}'")
    return entry[name]


def _int_keyed(content, path, what: str) -> dict[int, Any]:
    """Checks that a JSON object has integer keys ("3", "000003"); returns it keyed by int, sorted."""
    if not isinstance(content, dict):
        raise _err(path, "", f"expected a JSON object keyed by {what} id, got {type(content).__name__}")
    out = {}
    for key, value in content.items():
        try:
            k = int(key)
        except ValueError:
            raise _err(path, "", f"expected integer {what} ids as keys, got {key!r}") from None
        out[k] = value
    return dict(sorted(out.items()))


def _tolist(x, name: str, shape: tuple[int, ...], path=None) -> list:
    a = np.asarray(x, dtype=np.float64)
    if a.size != math.prod(shape):
        raise ValueError(
            f"{path}: " * (path is not None) + f"{name}: expected {math.prod(shape)} numbers "
            f"(shape {shape}), got shape {a.shape}"
        )
    if not np.isfinite(a).all():
        raise ValueError(f"{path}: " * (path is not None) + f"{name}: expected finite values, got NaN or inf")
    return a.reshape(-1).tolist()


def orthonormalize(R) -> np.ndarray:
    """The nearest rotation (Frobenius norm) of each (..., 3, 3) matrix, as float64 numpy.

    :func:`pymeshpose.geometry.orthonormalize` (the one definition) on numpy arrays. BOP ground truth
    is stored with 8 decimals and has |det(R) - 1| up to ~0.014, so losses and metrics that assume
    R^T R = I get this projection.
    """
    M = np.asarray(R, dtype=np.float64)
    if M.shape[-2:] != (3, 3):
        raise ValueError(f"R: expected shape (..., 3, 3), got {M.shape}")
    return _orthonormalize(torch.from_numpy(np.ascontiguousarray(M))).numpy()
