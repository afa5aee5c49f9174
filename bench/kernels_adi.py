"""Benchmark section: pose errors over many poses of one object (``python bench/kernels.py --only adi``).

adi over P = 1000 poses (100 with --quick) of points sampled on the LM-O ape's surface (5000 and
20000 points), ours (a ModelIndex built in the timed call, then one batched call: the call builds
the grid cells' candidate lists it needs, cpp/metrics/cell_lists.hpp, and that is timed too) against

* the BOP toolkit's way (bop_toolkit_lib/pose_error.py ``adi``): per pose, a scipy cKDTree over the
  transformed estimate, queried with the transformed ground truth. Single-threaded, as the toolkit
  runs it. Timed on a subset of the poses and scaled to P (the case says which);
* brute force: torch.cdist between the two transformed point sets in chunks (torch's threads),
  on fewer poses, scaled.

The values must equal the toolkit's to 1e-9 relative (float64); the section prints the largest
difference and a row fails when it is larger. Reported as well: ours on an index whose lists a
first evaluation of the same poses has built (a later evaluation, as in a loop over a dataset), and
add against numpy vectorised over poses.

Poses: ground truth random rotations 0.5 to 1.5 m in front of the camera; estimates a rotation of
up to 15 degrees and ~10 mm off for 90% of them (a working estimator), arbitrary for the rest.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from _timing import median_ms, row
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pymeshpose.metrics import ModelIndex, add, adi

MODEL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "lmo" / "models_eval" / "obj_000001.ply"
TARGET_SPEEDUP = 5.0
MAX_REL_DIFF = 1e-9


def _model_points(n: int) -> tuple[np.ndarray, str]:
    import trimesh

    if MODEL.is_file():
        points, _ = trimesh.sample.sample_surface(trimesh.load(MODEL), n, seed=0)
        return np.ascontiguousarray(points, dtype=np.float64), "LM-O obj 1 surface"
    # Without the data: an ellipsoid of the ape's size.
    rng = np.random.default_rng(0)
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True) * [38.0, 39.0, 46.0], "ellipsoid (LM-O not found)"


def _poses(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    R_gt = Rotation.random(count, random_state=seed).as_matrix()
    t_gt = np.column_stack(
        [rng.uniform(-150, 150, count), rng.uniform(-100, 100, count), rng.uniform(500, 1500, count)]
    )
    axis = rng.normal(size=(count, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    delta = Rotation.from_rotvec(axis * np.radians(rng.uniform(0, 15, (count, 1))))
    R_est = (delta * Rotation.from_matrix(R_gt)).as_matrix()
    lost = rng.random(count) < 0.1
    R_est[lost] = Rotation.random(int(lost.sum()), random_state=seed + 1).as_matrix()
    t_est = t_gt + rng.normal(scale=10.0 / np.sqrt(3), size=(count, 3))
    return R_gt, t_gt, R_est, t_est


def _transform(points, R, t):
    return points @ R.T + t


def bop_adi(points, R_gt, t_gt, R_est, t_est) -> np.ndarray:
    return np.array(
        [
            cKDTree(_transform(points, R_est[i], t_est[i])).query(_transform(points, R_gt[i], t_gt[i]), k=1)[0].mean()
            for i in range(len(R_gt))
        ]
    )


def brute_adi(points, R_gt, t_gt, R_est, t_est, chunk: int = 512) -> np.ndarray:
    out = []
    for i in range(len(R_gt)):
        est = torch.from_numpy(_transform(points, R_est[i], t_est[i]))
        gt = torch.from_numpy(_transform(points, R_gt[i], t_gt[i]))
        total = sum(
            float(torch.cdist(gt[s : s + chunk], est).min(dim=1).values.sum()) for s in range(0, len(gt), chunk)
        )
        out.append(total / len(gt))
    return np.array(out)


def numpy_add(points, R_gt, t_gt, R_est, t_est, chunk: int = 50) -> np.ndarray:
    out = []
    for s in range(0, len(R_gt), chunk):
        e = np.einsum("pij,nj->pni", R_est[s : s + chunk], points) + t_est[s : s + chunk, None]
        g = np.einsum("pij,nj->pni", R_gt[s : s + chunk], points) + t_gt[s : s + chunk, None]
        out.append(np.linalg.norm(e - g, axis=-1).mean(axis=-1))
    return np.concatenate(out)


def _timed(fn):
    start = time.perf_counter()
    value = fn()
    return value, (time.perf_counter() - start) * 1e3


def _model_cases(n: int, poses, threads: int, quick: bool) -> list[dict]:
    count = len(poses[0])
    points, source = _model_points(n)
    case = f"N={n} {source}, P={count}"
    rows = []

    ours_value = adi(ModelIndex(points), *poses)
    ours_ms = median_ms(lambda: adi(ModelIndex(points), *poses), repeat=3 if quick else 5, warmup=1)

    subset = min(count, (20 if quick else 200) if n <= 5000 else (10 if quick else 50))
    bop_value, bop_ms = _timed(lambda: bop_adi(points, *(p[:subset] for p in poses)))
    rel = float(np.max(np.abs(ours_value[:subset] - bop_value) / bop_value))
    print(
        f"adi N={n}, threads={threads}: max relative difference to the BOP toolkit "
        f"{rel:.1e} over {subset} poses (required <= {MAX_REL_DIFF:g})"
    )
    r = row(
        "adi",
        case,
        ours_ms,
        f"bop_toolkit cKDTree/pose ({subset} poses, scaled)",
        bop_ms * count / subset,
        TARGET_SPEEDUP,
    )
    r["max_rel_diff"] = rel
    r["ok"] = bool(r["ok"] and rel <= MAX_REL_DIFF)
    rows.append(r)

    warm = ModelIndex(points)
    adi(warm, *poses)
    warm_ms = median_ms(lambda: adi(warm, *poses), repeat=3 if quick else 5, warmup=1)
    r = row(
        "adi",
        case + ", lists built",
        warm_ms,
        f"bop_toolkit cKDTree/pose ({subset} poses, scaled)",
        bop_ms * count / subset,
        None,
    )
    r["max_rel_diff"] = float(np.max(np.abs(adi(warm, *poses)[:subset] - bop_value) / bop_value))
    r["grid"] = {
        "cells": warm._cells.num_cells,
        "cell_mm": warm._cells.cell_size,
        "lists": warm._cells.built,
        "list_MiB": warm._cells.entries * 4 / 2**20,
    }
    rows.append(r)

    brute_count = min(count, (4 if quick else 20) if n <= 5000 else (1 if quick else 3))
    brute_value, brute_ms = _timed(lambda: brute_adi(points, *(p[:brute_count] for p in poses)))
    r = row(
        "adi", case, ours_ms, f"torch.cdist chunks ({brute_count} poses, scaled)", brute_ms * count / brute_count, None
    )
    r["max_rel_diff"] = float(np.max(np.abs(ours_value[:brute_count] - brute_value) / brute_value))
    rows.append(r)

    add_ms = median_ms(lambda: add(points, *poses), repeat=5 if quick else 10, warmup=1)
    np_value, np_ms = _timed(lambda: numpy_add(points, *poses))
    r = row("add", case, add_ms, "numpy einsum over poses", np_ms, None)
    r["max_rel_diff"] = float(np.max(np.abs(add(points, *poses) - np_value) / np_value))
    rows.append(r)
    return rows


def cases(threads: int, quick: bool) -> list[dict]:
    poses = _poses(100 if quick else 1000)
    return [r for n in (5000, 20000) for r in _model_cases(n, poses, threads, quick)]
