"""Training checkpoints: the file format (:mod:`pymeshpose.models.checkpoint`, re-exported here)
and the random-number-generator state a resumed run restores."""

from __future__ import annotations

import random
from typing import Any, Mapping

import numpy as np
import torch

from pymeshpose.models.checkpoint import (  # noqa: F401  (the format, re-exported for training's users)
    FORMAT_VERSION,
    REQUIRED_KEYS,
    CheckpointError,
    check_checkpoint,
    load_checkpoint,
    read_weights_file,
    save_checkpoint,
)


def rng_state() -> dict[str, Any]:
    """The states of torch's (CPU and CUDA), numpy's legacy and Python's random generators, as plain data."""
    np_state = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": {"version": py_version, "state": list(py_state), "gauss_next": py_gauss},
        "cuda": [],
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = [s.cpu() for s in torch.cuda.get_rng_state_all()]
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restores the generators from :func:`rng_state`'s output."""
    torch.set_rng_state(state["torch"].cpu())
    n = state["numpy"]
    np.random.set_state(
        ("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss_next"]))
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
