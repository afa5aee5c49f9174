"""The LINEMOD train/test protocol: ~15% of each object's sequence for training, spread over rotations.

BB8 (Rad and Lepetit, 2017), followed by the paper (section 4), trains on 15% of each LINEMOD
sequence, chosen "so that the selected images have a relative pose between each other larger than
pi/12", and tests on the rest. The paper gives no algorithm; :func:`select_training_poses` does:

1. Greedy pass: visit the poses in a seeded random order and keep a pose when its rotation angle to
   every pose kept so far exceeds ``min_angle``. The kept set satisfies the pairwise constraint.
2. Size to ``n = round(fraction * N)`` (at least 1 for a non-empty sequence):
   - too many kept: keep ``n`` of them by farthest-point sampling (start with the first kept pose,
     then repeatedly the kept pose whose smallest angle to the chosen ones is largest), so the
     chosen ones still satisfy the pairwise constraint and stay spread;
   - too few kept (the sequence is too dense for the threshold and the fraction): top up with the
     other poses by the same farthest-point rule, so the added poses are the ones farthest from
     what is chosen. Only the greedy ones then satisfy the constraint; :func:`min_pairwise_angle`
     says how far the result is from it.

The rotation angle between R1 and R2 is the geodesic angle of ``R1^T R2`` in [0, pi]
(:func:`pymeshpose.geometry.rotation_angle`); object symmetries are not taken into account (as in BB8).
"""

from __future__ import annotations

import os

import numpy as np
import torch

from pymeshpose.data.bop import BopDataset, load_json, save_json
from pymeshpose.geometry import rotation_angle

__all__ = [
    "linemod_split",
    "load_split",
    "min_pairwise_angle",
    "rotation_angles",
    "save_split",
    "select_training_poses",
    "split_sequence",
]


def _check_rotations(R, name: str) -> np.ndarray:
    if not isinstance(R, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array, got {type(R).__name__}")
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise ValueError(f"{name}: expected shape (N, 3, 3), got {R.shape}")
    if not np.isfinite(R).all():
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return R.astype(np.float64, copy=False)


def rotation_angles(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Pairwise rotation angles ``theta[i, j]`` = the angle of ``R1[i]^T R2[j]``.

    Args:
        R1: (N, 3, 3) rotation matrices.
        R2: (M, 3, 3) rotation matrices.

    Returns:
        (N, M) float64 angles in radians, in [0, pi] (slightly non-orthonormal inputs, e.g.
        LINEMOD's GT, are tolerated; see :func:`pymeshpose.geometry.rotation_angle`).
    """
    a = torch.from_numpy(np.ascontiguousarray(_check_rotations(R1, "R1")))
    b = torch.from_numpy(np.ascontiguousarray(_check_rotations(R2, "R2")))
    out = np.empty((len(a), len(b)))
    rows = max(1, 2**20 // max(1, len(b)))  # bounds the (rows, M, 3, 3) temporaries to ~100 MB
    for i in range(0, len(a), rows):
        out[i : i + rows] = rotation_angle(a[i : i + rows, None], b[None]).numpy()
    return out


def min_pairwise_angle(R: np.ndarray) -> float:
    """Smallest rotation angle (radians) between two distinct poses of ``R`` (N, 3, 3); inf for N < 2."""
    R = _check_rotations(R, "R")
    if len(R) < 2:
        return float("inf")
    theta = rotation_angles(R, R)
    np.fill_diagonal(theta, np.inf)
    return float(theta.min())


def _farthest_points(theta: np.ndarray, chosen: list[int], candidates: np.ndarray, count: int) -> list[int]:
    """Adds ``count`` of ``candidates`` to ``chosen`` by farthest-point sampling in ``theta`` (N, N)."""
    chosen = list(chosen)
    candidates = np.asarray(candidates, dtype=np.int64)
    if count <= 0 or len(candidates) == 0:
        return chosen
    if chosen:
        dist = theta[np.ix_(candidates, chosen)].min(axis=1)
    else:
        dist = np.full(len(candidates), np.inf)
    available = np.ones(len(candidates), dtype=bool)
    for _ in range(min(count, len(candidates))):
        # np.argmax takes the first maximum: ties go to the earlier candidate, deterministically.
        k = int(np.argmax(np.where(available, dist, -1.0)))
        available[k] = False
        chosen.append(int(candidates[k]))
        dist = np.minimum(dist, theta[candidates, candidates[k]])
    return chosen


def select_training_poses(
    rotations: np.ndarray, fraction: float = 0.15, min_angle: float = np.pi / 12, seed: int = 0
) -> np.ndarray:
    """Chooses the training poses of one sequence (BB8's LINEMOD protocol; see the module docstring).

    Args:
        rotations: (N, 3, 3) GT rotations of the sequence (model to camera).
        fraction: share of the sequence to choose, in (0, 1]; ``n = max(1, round(fraction * N))``.
        min_angle: the pairwise rotation-angle threshold in radians (pi/12 = 15 degrees), >= 0.
        seed: seeds the visiting order of the greedy pass.

    Returns:
        (n,) int64 indices into ``rotations``, sorted ascending; empty for N = 0.
    """
    R = _check_rotations(rotations, "rotations")
    if not (0.0 < fraction <= 1.0):
        raise ValueError(f"fraction: expected 0 < fraction <= 1, got {fraction}")
    if not (min_angle >= 0.0 and np.isfinite(min_angle)):
        raise ValueError(f"min_angle: expected a finite angle >= 0 (radians), got {min_angle}")
    N = len(R)
    if N == 0:
        return np.zeros(0, dtype=np.int64)
    n = max(1, round(fraction * N))
    theta = rotation_angles(R, R)
    order = np.random.default_rng(seed).permutation(N)
    greedy: list[int] = []
    for i in order:
        if not greedy or theta[i, greedy].min() > min_angle:
            greedy.append(int(i))
    if len(greedy) >= n:
        chosen = _farthest_points(theta, [greedy[0]], np.array(greedy[1:]), n - 1)
    else:
        rest = np.setdiff1d(np.arange(N), greedy)
        chosen = _farthest_points(theta, greedy, rest, n - len(greedy))
    return np.sort(np.array(chosen, dtype=np.int64))


def split_sequence(
    im_ids, rotations: np.ndarray, fraction: float = 0.15, min_angle: float = np.pi / 12, seed: int = 0
) -> dict[str, list[int]]:
    """Splits one object's sequence into training and test images by :func:`select_training_poses`.

    Args:
        im_ids: (N,) image ids of the sequence (BOP ``im_id``), one per rotation.
        rotations: (N, 3, 3) the object's GT rotation in each image.
        fraction, min_angle, seed: as in :func:`select_training_poses`.

    Returns:
        ``{"train": [...], "test": [...]}``: sorted image ids, disjoint, together all of ``im_ids``.
    """
    ids = np.asarray(im_ids, dtype=np.int64).reshape(-1)
    R = _check_rotations(rotations, "rotations")
    if len(ids) != len(R):
        raise ValueError(f"im_ids: expected {len(R)} ids (one per rotation), got {len(ids)}")
    if len(np.unique(ids)) != len(ids):
        raise ValueError("im_ids: expected distinct image ids, got duplicates")
    train = select_training_poses(R, fraction, min_angle, seed)
    is_train = np.zeros(len(ids), dtype=bool)
    is_train[train] = True
    return {"train": sorted(int(i) for i in ids[is_train]), "test": sorted(int(i) for i in ids[~is_train])}


def linemod_split(
    bop_root,
    dataset: str,
    split: str,
    obj_id: int,
    fraction: float = 0.15,
    min_angle: float = np.pi / 12,
    seed: int = 0,
) -> dict[str, list[list[int]]]:
    """The LINEMOD protocol on a BOP split: ``obj_id``'s images divided by :func:`select_training_poses`.

    The sequence is every image of the split holding ``obj_id`` (in BOP's LINEMOD each object's
    sequence is one scene), its pose the first instance of ``obj_id`` in the image.

    Args:
        bop_root, dataset, split: the BOP split (e.g. ``lm``, ``test``).
        obj_id: the object.
        fraction, min_angle, seed: as in :func:`select_training_poses`.

    Returns:
        ``{"train": [[scene_id, im_id], ...], "test": [...]}``, sorted, disjoint, together every image of
        the sequence (JSON-serialisable; ``pymeshpose synth --source-images`` reads it).
    """
    ds = BopDataset(bop_root, dataset, split, obj_ids=[int(obj_id)])
    keys, rotations = [], []
    for key in ds.image_keys:
        inst = next(i for i in ds.image(*key).instances if i.obj_id == int(obj_id))
        keys.append(key)
        rotations.append(inst.R)
    R = np.array(rotations, dtype=np.float64).reshape(-1, 3, 3)
    train = set(select_training_poses(R, fraction, min_angle, seed).tolist())
    return {
        "train": [list(k) for j, k in enumerate(keys) if j in train],
        "test": [list(k) for j, k in enumerate(keys) if j not in train],
    }


def save_split(path: str | os.PathLike, split: dict) -> None:
    """Writes a split (e.g. ``{"train": [...], "test": [...]}``, JSON-serialisable) atomically."""
    save_json(path, split)


def load_split(path: str | os.PathLike) -> dict:
    """Reads a split written by :func:`save_split`."""
    return load_json(path)
