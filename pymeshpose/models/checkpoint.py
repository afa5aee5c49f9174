"""The checkpoint format: atomic writes and weights-only loading (below training and inference,
which both read these files).

A checkpoint is a ``torch.save`` of a dict holding only tensors, dicts, lists, tuples, numbers,
strings, booleans and None, so that ``torch.load(..., weights_only=True)`` reads it and no pickled
object is ever executed. Keys written by the training loop:

    format_version  int, :data:`FORMAT_VERSION`
    obj_id          int, BOP object id the model was trained for
    fingerprint     str, fingerprint of the object's mesh hierarchy (the graph the model is built on)
    config          dict, :meth:`pymeshpose.train.TrainConfig.to_dict`
    epoch           int, completed epochs
    epoch_step      int, optimiser steps done in the current (incomplete) epoch, 0 at an epoch's end
    step            int, optimiser steps done in total
    model           dict, the model's state_dict
    optimizer       dict, the optimizer's state_dict
    rng             list, one :func:`pymeshpose.train.checkpoint.rng_state` per process of the run
                    (rank order)
    history         list of dicts, one log row per completed epoch
    best            dict or None, the log row of the best epoch so far
    epoch_sums      dict, running loss sums of the current epoch (for a mid-epoch resume)
"""

from __future__ import annotations

import os
from typing import Any, Mapping

import torch

from pymeshpose._io import atomic_write
from pymeshpose.models.release import CheckpointError, is_release, read_weights_file

__all__ = [
    "FORMAT_VERSION",
    "REQUIRED_KEYS",
    "CheckpointError",
    "check_checkpoint",
    "load_checkpoint",
    "read_weights_file",
    "save_checkpoint",
]

FORMAT_VERSION = 1
REQUIRED_KEYS = (
    "format_version",
    "obj_id",
    "fingerprint",
    "config",
    "epoch",
    "epoch_step",
    "step",
    "model",
    "optimizer",
    "rng",
    "history",
    "best",
    "epoch_sums",
)


def save_checkpoint(path: str | os.PathLike, state: Mapping[str, Any]) -> None:
    """Writes ``state`` (plus ``format_version``) to ``path`` atomically.

    Args:
        path: destination file, e.g. ``RUN_DIR/last.pt``.
        state: the keys listed in this module's docstring (``format_version`` is added); values must
            be weights-only types (tensors, containers, numbers, strings, None).

    Raises:
        TypeError: a value that ``weights_only`` loading would refuse.
    """
    payload = {"format_version": FORMAT_VERSION, **state}
    _check_plain(payload, "state")
    atomic_write(path, lambda f: torch.save(payload, f), durable=True)


def load_checkpoint(
    path: str | os.PathLike,
    *,
    obj_id: int | None = None,
    fingerprint: str | None = None,
    map_location: str | torch.device = "cpu",
) -> dict[str, Any]:
    """Reads a checkpoint written by :func:`save_checkpoint`, with ``torch.load(weights_only=True)``.

    Args:
        path: the checkpoint file.
        obj_id: when given, the object id the checkpoint must have been trained for.
        fingerprint: when given, the mesh-hierarchy fingerprint it must carry.
        map_location: where tensors are loaded.

    Returns:
        The checkpoint dict (keys in this module's docstring).

    Raises:
        CheckpointError: the file is missing, truncated or corrupt, holds pickled objects
            (refused, never executed), has another format version, lacks keys, or belongs to
            another object or mesh hierarchy. The message names the file.
    """
    return check_checkpoint(read_weights_file(path, map_location), path, obj_id=obj_id, fingerprint=fingerprint)


def check_checkpoint(
    state: Any, path: str | os.PathLike, *, obj_id: int | None = None, fingerprint: str | None = None
) -> dict[str, Any]:
    """:func:`load_checkpoint`'s checks of a file already read (``read_weights_file``): ``state``, or
    CheckpointError naming ``path``."""
    if is_release(state):
        raise CheckpointError(f"{path}: a release file (for inference, PoseEstimator.load), not a training checkpoint")
    if not isinstance(state, dict) or "format_version" not in state:
        raise CheckpointError(f"{path}: not a pymeshpose checkpoint (no format_version)")
    version = state["format_version"]
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {version!r}, this pymeshpose reads version {FORMAT_VERSION}"
        )
    missing = [k for k in REQUIRED_KEYS if k not in state]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {', '.join(missing)}")
    if obj_id is not None and state["obj_id"] != obj_id:
        raise CheckpointError(f"{path}: checkpoint is for object {state['obj_id']}, expected object {obj_id}")
    if fingerprint is not None and state["fingerprint"] != fingerprint:
        raise CheckpointError(
            f"{path}: checkpoint was trained on mesh hierarchy {state['fingerprint']!r}, "
            f"the object's hierarchy now is {fingerprint!r}"
        )
    return state


_PLAIN = (bool, int, float, str, type(None), torch.Tensor, torch.dtype, torch.Size)


def _check_plain(value: Any, where: str) -> None:
    if isinstance(value, _PLAIN):
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, (str, int)):
                raise TypeError(f"{where}: expected str or int keys, got {type(k).__name__}")
            _check_plain(v, f"{where}[{k!r}]")
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
        return
    raise TypeError(
        f"{where}: expected tensors, containers, numbers or strings (weights-only), got {type(value).__name__}"
    )
