"""The BOP19 results CSV: ``scene_id,im_id,obj_id,score,R,t,time``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from pymeshpose._io import atomic_write_bytes
from pymeshpose.data.bop._validate import (
    _err,
    _tolist,
)

# ----------------------------------------------------------------------------------------------
# BOP results CSV (bop19 format)
# ----------------------------------------------------------------------------------------------

_RESULTS_HEADER = "scene_id,im_id,obj_id,score,R,t,time"


def load_bop_results(path) -> list[dict]:
    """Loads pose estimates in the BOP19 CSV format.

    Each line: ``scene_id,im_id,obj_id,score,R,t,time`` with R 9 space-separated numbers (row-major), t 3
    numbers (mm), time in seconds (-1 when unknown; the same for all estimates of one image). The header
    line is optional.

    Returns:
        [{"scene_id", "im_id", "obj_id": int, "score": float, "R": (3, 3) float64, "t": (3,) float64 mm,
        "time": float s}, ...] in file order.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file not found")
    rows = []
    with open(path, encoding="utf-8") as f:
        for line_no, line in enumerate(f, start=1):
            line = line.strip()
            if not line or (line_no == 1 and line.replace(" ", "") == _RESULTS_HEADER):
                continue
            where = f"line {line_no}"
            elems = line.split(",")
            if len(elems) != 7:
                raise _err(path, where, f"expected 7 comma-separated fields ({_RESULTS_HEADER}), got {len(elems)}")
            try:
                ints = [int(e) for e in elems[:3]]
                score, time = float(elems[3]), float(elems[6])
                R = [float(x) for x in elems[4].split()]
                t = [float(x) for x in elems[5].split()]
            except ValueError as e:
                raise _err(path, where, f"cannot parse a number ({e})") from None
            if len(R) != 9:
                raise _err(path, where, f"'R' expected 9 numbers, got {len(R)}")
            if len(t) != 3:
                raise _err(path, where, f"'t' expected 3 numbers, got {len(t)}")
            if not all(math.isfinite(x) for x in R + t + [score, time]):
                raise _err(path, where, "expected finite numbers, got NaN or inf")
            rows.append(
                {
                    "scene_id": ints[0],
                    "im_id": ints[1],
                    "obj_id": ints[2],
                    "score": score,
                    "R": np.array(R).reshape(3, 3),
                    "t": np.array(t),
                    "time": time,
                }
            )
    return rows


def save_bop_results(path, rows: Sequence[dict]) -> None:
    """Saves pose estimates in the BOP19 CSV format (see :func:`load_bop_results`), atomically.

    Args:
        rows: dicts with scene_id, im_id, obj_id (int), score (float), R (3, 3), t (3,) mm, and optionally
            time (s; -1 when absent). Numbers are written with ``repr`` precision, so a round trip is exact.
    """
    lines = [_RESULTS_HEADER]
    for k, r in enumerate(rows):
        R = _tolist(r["R"], f"rows[{k}]: R", (3, 3))
        t = _tolist(r["t"], f"rows[{k}]: t", (3,))
        score, time = float(r["score"]), float(r.get("time", -1.0))
        if not (math.isfinite(score) and math.isfinite(time)):
            raise ValueError(f"rows[{k}]: expected a finite score and time, got {score}, {time}")
        lines.append(
            f"{int(r['scene_id'])},{int(r['im_id'])},{int(r['obj_id'])},{score!r},"
            f"{' '.join(map(repr, R))},{' '.join(map(repr, t))},{time!r}"
        )
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode("utf-8"))
