"""The pose-network training task: data, model, loss and validation for one object of a BOP dataset.

:func:`train` is what ``pymeshpose train`` runs: it checks the dataset, joins the process group
when launched by torchrun, builds the :class:`~pymeshpose.train.loop.TrainTask` with
:func:`build_task` and hands it to :func:`~pymeshpose.train.loop.fit`.

Validation (each epoch, on ROI crops around the ground-truth boxes, without augmentation) lifts the
predicted pose with :func:`pymeshpose.train.lifting.lift_from_mask_box` and reports, per sample
averaged over the held-out set:

    add_recall   ADD (ADI for symmetric objects) < add_threshold x diameter
    proj_recall  mean 2D projection error < proj_threshold pixels
    rot_err_deg  rotation error in degrees (the smallest over the object's symmetries)
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from pymeshpose.train import distributed as D
from pymeshpose.train.config import TrainConfig
from pymeshpose.train.loop import FitResult, fit


class DatasetError(Exception):
    """The dataset named by the config is missing or unusable; the message names the path."""


def check_dataset(config: TrainConfig) -> None:
    """Raises :class:`DatasetError` unless the config's dataset, splits and object model exist."""
    root = Path(config.bop_root) / config.dataset
    if not root.is_dir():
        raise DatasetError(f"dataset not found: {root} (check --bop-root and --dataset; "
                           f"'pymeshpose synth' writes a synthetic one)")
    for split in (config.split, config.val_split):
        if split is not None and not (root / split).is_dir():
            raise DatasetError(f"split not found: {root / split} (folders in {root}: "
                               f"{', '.join(sorted(p.name for p in root.iterdir() if p.is_dir())) or 'none'})")
    model = root / "models" / f"obj_{config.obj_id:06d}.ply"
    if not model.is_file():
        raise DatasetError(f"object model not found: {model} (check --obj)")


def split_by_image(image_keys: Sequence[tuple[int, int]], fraction: float, seed: int) -> np.ndarray:
    """Which samples go to validation: ``fraction`` of the distinct images, drawn from ``seed``.

    Every sample of an image lands on the same side, so no image is seen in both sets. The number
    of validation images is round(fraction x images), at least 1 and at most images - 1 when
    fraction > 0 and there are 2 images or more.

    Args:
        image_keys: per sample, its (scene_id, im_id).
        fraction: in [0, 1).
        seed: the draw's seed (the same seed gives the same split).

    Returns:
        (N,) bool, True for the validation samples.
    """
    keys = sorted({(int(s), int(i)) for s, i in image_keys})
    n = len(keys)
    n_val = int(round(fraction * n))
    if fraction > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    else:
        n_val = 0
    order = np.random.default_rng(np.random.SeedSequence([seed, 0x5E1])).permutation(n)
    held = {keys[k] for k in order[:n_val]}
    return np.array([(int(s), int(i)) in held for s, i in image_keys], dtype=bool)


def train(config: TrainConfig, run_dir: str | Path, *, resume: bool = False) -> FitResult:
    """Trains the pose network as ``config`` says, writing checkpoints and logs to ``run_dir``.

    Under torchrun (WORLD_SIZE > 1 in the environment) every process calls this; it joins the
    process group (gloo on CPU, NCCL on CUDA) and leaves it at the end.

    Raises:
        DatasetError: the dataset, a split or the object model is missing.
        CheckpointError: ``resume`` with a missing, corrupt or incompatible last.pt.
        FileExistsError: ``run_dir`` already holds a run and ``resume`` is False.
    """
    check_dataset(config)
    ctx = D.init_distributed(config.device)
    try:
        task = build_task(config)
        return fit(task, config, run_dir, resume=resume, ctx=ctx)
    finally:
        D.shutdown(ctx)
