"""Detections as the pose estimator takes them: boxes of known objects in any accepted form.

:func:`parse_detections` reads a list of dicts (``obj_id`` or ``category_id``, optional ``score``,
and ``box`` = (x0, y0, x1, y1) in continuous pixel coordinates, pixel centres at integers, or a
COCO/BOP ``bbox`` = [x, y, w, h]), an (N, 5) / (N, 6) array ``[obj_id, x0, y0, x1, y1(, score)]``,
or the :class:`pymeshpose.models.detector.Detections` of the package's detector.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np
import torch

from pymeshpose.geometry.boxes import coco_to_corners as coco_to_box
from pymeshpose.models.detector import Detections

__all__ = ["parse_detections"]


def parse_detections(detections) -> list[tuple[int, np.ndarray, float | None]]:
    """Detections in any accepted form (module docstring) -> [(obj_id, box (4,) x0 y0 x1 y1, score or None)].

    Raises:
        TypeError: an unsupported container. ValueError: a malformed entry (named by its index).
    """
    out: list[tuple[int, np.ndarray, float | None]] = []
    if isinstance(detections, Detections):
        boxes = detections.boxes.detach().cpu().double().numpy()
        for k in range(len(boxes)):
            out.append((int(detections.obj_ids[k]), boxes[k], float(detections.scores[k])))
        return out
    if isinstance(detections, (np.ndarray, torch.Tensor)):
        arr = np.asarray(
            detections.detach().cpu() if isinstance(detections, torch.Tensor) else detections, dtype=np.float64
        )
        if arr.size == 0:
            return out
        if arr.ndim != 2 or arr.shape[1] not in (5, 6):
            raise ValueError(
                f"detections: expected an array (N, 5) [obj_id, x0, y0, x1, y1] or (N, 6) [..., score], "
                f"got shape {arr.shape}"
            )
        for k, row in enumerate(arr):
            if row[0] != round(row[0]):
                raise ValueError(f"detections[{k}]: expected an integer obj_id, got {row[0]}")
            out.append((int(row[0]), _check_box(row[1:5], k), None if arr.shape[1] == 5 else float(row[5])))
        return out
    if not isinstance(detections, (list, tuple)):
        raise TypeError(
            f"detections: expected None, a list of dicts, an (N, 5|6) array or Detections, "
            f"got {type(detections).__name__}"
        )
    for k, d in enumerate(detections):
        if not isinstance(d, Mapping):
            raise TypeError(f"detections[{k}]: expected a dict, got {type(d).__name__}")
        obj_id = d.get("obj_id", d.get("category_id"))
        if obj_id is None:
            raise ValueError(f"detections[{k}]: expected an 'obj_id' (or 'category_id') entry, got keys {sorted(d)}")
        if "box" in d:
            box = _check_box(d["box"], k)
        elif "bbox" in d:
            box = coco_to_box(_check_box(d["bbox"], k, xywh=True))
        else:
            raise ValueError(
                f"detections[{k}]: expected a 'box' (x0, y0, x1, y1) or a 'bbox' [x, y, w, h], got keys {sorted(d)}"
            )
        score = d.get("score")
        out.append((int(obj_id), box, None if score is None else float(score)))
    return out


def _check_box(box, k: int, xywh: bool = False) -> np.ndarray:
    b = np.asarray(box, dtype=np.float64).reshape(-1)
    name = "bbox" if xywh else "box"
    if b.shape != (4,) or not np.isfinite(b).all():
        raise ValueError(f"detections[{k}]: {name}: expected 4 finite numbers, got {list(np.ravel(box))}")
    if (xywh and (b[2] <= 0 or b[3] <= 0)) or (not xywh and (b[2] <= b[0] or b[3] <= b[1])):
        what = "w, h > 0" if xywh else "x1 > x0 and y1 > y0"
        raise ValueError(f"detections[{k}]: {name}: expected {what}, got {b.tolist()}")
    return b
