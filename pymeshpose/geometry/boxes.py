"""2D boxes: the BOP and COCO [x, y, w, h] conventions, corners, and the square ROI of the pose network.

Pixel coordinates are OpenCV's and BOP's: u right, v down, the pixel in row i, column j has its
centre at (u, v) = (j, i) and covers [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]. A box in *corners* is
``(x0, y0, x1, y1)`` in these continuous coordinates (what the detector predicts, what an ROI is).

Two integer conventions name a box by ``[x, y, w, h]``, and they differ by one pixel:

* **BOP** (``bbox_obj``, ``bbox_visib`` of scene_gt_info.json; the toolkit's ``calc_2d_bbox``):
  x, y the first column and row of the mask, ``w = x_max - x_min``, ``h = y_max - y_min``; the box
  holds ``w + 1`` columns: corners ``(x - 0.5, y - 0.5, x + w + 0.5, y + h + 0.5)``.
* **COCO** (detections from most 2D detectors, ``"bbox"`` of a detection entry): pixel edges at
  integers, the extent is w: corners ``(x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5)`` here.

The pose network's ROI is the square of side ``pad * max(x1 - x0, y1 - y0)`` about a box's centre
(:func:`square_roi`; :data:`ROI_PAD` = 1.5, the paper's), for ground-truth boxes at training and
for detections at inference alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "ROI_PAD",
    "bop_to_corners",
    "coco_to_corners",
    "corners_to_bop",
    "corners_to_coco",
    "mask_to_bop",
    "square_roi",
]

#: The ROI's side over the box's longer extent (the paper's 1.5).
ROI_PAD = 1.5


def _xywh(bbox, name: str) -> tuple[float, float, float, float]:
    try:
        x, y, w, h = (float(v) for v in np.asarray(bbox, dtype=np.float64).reshape(-1))
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 4 numbers [x, y, w, h], got {bbox!r}") from None
    if not all(math.isfinite(v) for v in (x, y, w, h)):
        raise ValueError(f"{name}: expected finite numbers, got {[x, y, w, h]}")
    return x, y, w, h


def _corners(box, name: str = "box") -> tuple[float, float, float, float]:
    try:
        x0, y0, x1, y1 = (float(v) for v in np.asarray(box, dtype=np.float64).reshape(-1))
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 4 numbers (x0, y0, x1, y1), got {box!r}") from None
    if not (x1 > x0 and y1 > y0 and all(math.isfinite(v) for v in (x0, y0, x1, y1))):
        raise ValueError(f"{name}: expected finite (x0, y0, x1, y1) with x1 > x0 and y1 > y0, got {[x0, y0, x1, y1]}")
    return x0, y0, x1, y1


def bop_to_corners(bbox: Sequence[float]) -> np.ndarray:
    """A BOP box [x, y, w, h] (w = x_max - x_min, w + 1 columns) as corners (x0, y0, x1, y1), float64.

    Raises:
        ValueError: not 4 finite numbers, or w or h < 0 (BOP's empty box is [-1, -1, -1, -1]).
    """
    x, y, w, h = _xywh(bbox, "bbox")
    if w < 0 or h < 0:
        raise ValueError(f"bbox: expected w, h >= 0 (a BOP box; the empty box is [-1, -1, -1, -1]), got {[x, y, w, h]}")
    return np.array([x - 0.5, y - 0.5, x + w + 0.5, y + h + 0.5])


def corners_to_bop(box: Sequence[float]) -> np.ndarray:
    """The BOP box [x, y, w, h] (int64) of the pixels whose centres lie in the corners' box (edges included).

    The inverse of :func:`bop_to_corners`; [-1, -1, -1, -1] (BOP's empty box) when no pixel centre
    lies inside.
    """
    x0, y0, x1, y1 = _corners(box)
    c0, r0, c1, r1 = math.ceil(x0), math.ceil(y0), math.floor(x1), math.floor(y1)
    if c1 < c0 or r1 < r0:
        return np.full(4, -1, np.int64)
    return np.array([c0, r0, c1 - c0, r1 - r0], dtype=np.int64)


def coco_to_corners(bbox: Sequence[float]) -> np.ndarray:
    """A COCO box [x, y, w, h] (pixel edges at integers, extent w) as corners (x0, y0, x1, y1), float64.

    Raises:
        ValueError: not 4 finite numbers, or w or h <= 0.
    """
    x, y, w, h = _xywh(bbox, "bbox")
    if w <= 0 or h <= 0:
        raise ValueError(f"bbox: expected a COCO box with w, h > 0, got {[x, y, w, h]}")
    return np.array([x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5])


def corners_to_coco(box: Sequence[float]) -> np.ndarray:
    """Corners (x0, y0, x1, y1) as a COCO box [x, y, w, h], float64 (the inverse of :func:`coco_to_corners`)."""
    x0, y0, x1, y1 = _corners(box)
    return np.array([x0 + 0.5, y0 + 0.5, x1 - x0, y1 - y0])


def mask_to_bop(mask: np.ndarray, offset: tuple[int, int] = (0, 0)) -> np.ndarray:
    """The BOP box of a mask's pixels (the toolkit's ``calc_2d_bbox``): [x, y, w, h] int64, -1s if empty.

    Args:
        mask: (H, W) bool (or anything nonzero where the object is).
        offset: (x, y) added to the box's corner (a mask cut out of a larger canvas).
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask: expected an (H, W) array, got shape {mask.shape}")
    cols = np.flatnonzero(mask.any(axis=0))
    if cols.size == 0:
        return np.full(4, -1, np.int64)
    rows = np.flatnonzero(mask.any(axis=1))
    return np.array([cols[0] + offset[0], rows[0] + offset[1], cols[-1] - cols[0], rows[-1] - rows[0]], np.int64)


def square_roi(box: Sequence[float], pad: float = ROI_PAD) -> np.ndarray:
    """The square ROI (x0, y0, x1, y1) about a box in corners: same centre, side ``pad * max(x1 - x0, y1 - y0)``.

    Args:
        box: (4,) corners, x1 > x0, y1 > y0 (a BOP box: :func:`bop_to_corners` first).
        pad: padding factor, finite, > 0.

    Returns:
        (4,) float64.
    """
    x0, y0, x1, y1 = _corners(box)
    if not (pad > 0 and math.isfinite(pad)):
        raise ValueError(f"pad: expected a finite factor > 0, got {pad}")
    cu, cv = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    half = 0.5 * pad * max(x1 - x0, y1 - y0)
    return np.array([cu - half, cv - half, cu + half, cv + half])
