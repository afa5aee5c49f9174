"""The pose-network training task: data, model, loss and validation for one object of a BOP dataset.

:func:`train` is what ``pymeshpose train`` runs: it checks the dataset, joins the process group
when launched by torchrun, builds the :class:`~pymeshpose.train.loop.TrainTask` with
:func:`build_task` and hands it to :func:`~pymeshpose.train.loop.fit`.

Validation (each epoch, on ROI crops around the ground-truth boxes, without augmentation) lifts the
predicted pose with :func:`pymeshpose.geometry.lifting.lift_from_mask_box` and reports, per sample
averaged over the held-out set:

    add_recall   ADD (ADI for symmetric objects) < add_threshold x diameter
    proj_recall  mean 2D projection error < proj_threshold pixels
    rot_err_deg  rotation error in degrees (the smallest over the object's symmetries)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import nn

from pymeshpose.geometry.lifting import MASK_MIN_FRACTION, lift_from_mask_box, mask_box_diagonal
from pymeshpose.train import distributed as D
from pymeshpose.train.config import TrainConfig
from pymeshpose.train.loop import FitResult, TrainTask, fit

LOSS_NAMES = ("L_s", "L_m", "L_c", "L_g", "L_v", "L_e", "L_l", "L_a", "L_r")


class DatasetError(Exception):
    """The dataset named by the config is missing or unusable; the message names the path."""


def check_dataset(config: TrainConfig) -> None:
    """Raises :class:`DatasetError` unless the config's dataset, splits and object model exist."""
    root = Path(config.bop_root) / config.dataset
    if not root.is_dir():
        raise DatasetError(
            f"dataset not found: {root} (check --bop-root and --dataset; 'pymeshpose synth' writes a synthetic one)"
        )
    for split in (config.split, config.val_split):
        if split is not None and not (root / split).is_dir():
            raise DatasetError(
                f"split not found: {root / split} (folders in {root}: "
                f"{', '.join(sorted(p.name for p in root.iterdir() if p.is_dir())) or 'none'})"
            )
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


class PoseLosses(nn.Module):
    """``losses(model, batch)`` of the pose task: the network on the ROI crops, then MeshPoseLoss.

    Returns {"total": L, "L_s", "L_m", ...}: batch means (see
    :class:`pymeshpose.models.losses.MeshPoseLoss`). A module, so that its buffers (canonical mesh,
    edges, symmetries) follow ``.to(device)``.

    Args:
        criterion: the :class:`~pymeshpose.models.losses.MeshPoseLoss`.
        pose_warmup: epochs over which L_a's weight ramps from 0 to the criterion's lambda_p
            (:attr:`TrainConfig.pose_warmup`); the loop reports progress by :meth:`set_progress`.
        teacher_forcing: epochs over which the GraphCNN's input hands over from the ground-truth
            mask and heatmap to the localizer's (:attr:`TrainConfig.teacher_forcing`).
    """

    def __init__(self, criterion: nn.Module, pose_warmup: float = 0.0, teacher_forcing: float = 0.0) -> None:
        super().__init__()
        if not pose_warmup >= 0:
            raise ValueError(f"pose_warmup: expected epochs >= 0, got {pose_warmup!r}")
        if not teacher_forcing >= 0:
            raise ValueError(f"teacher_forcing: expected epochs >= 0, got {teacher_forcing!r}")
        self.criterion = criterion
        self.pose_warmup = float(pose_warmup)
        self.teacher_forcing = float(teacher_forcing)
        self.progress = math.inf  # outside a training loop: the full weight

    def set_progress(self, epochs: float) -> None:
        """How far training is, in epochs (called by :func:`pymeshpose.train.loop.fit` before each step)."""
        self.progress = float(epochs)

    @property
    def pose_scale(self) -> float:
        """The fraction of lambda_p that L_a has now: min(1, progress / pose_warmup)."""
        return 1.0 if self.pose_warmup == 0 else min(1.0, self.progress / self.pose_warmup)

    @property
    def teacher_share(self) -> float:
        """The share of the ground-truth mask and heatmap in the GraphCNN's input now:
        max(0, 1 - progress / teacher_forcing) (0 where teacher_forcing is 0)."""
        return 0.0 if self.teacher_forcing == 0 else max(0.0, 1.0 - self.progress / self.teacher_forcing)

    def forward(self, model: nn.Module, batch: dict) -> dict[str, torch.Tensor]:
        share = self.teacher_share
        if share > 0:
            out = model(batch["image"], batch["masks"][0], batch["heatmaps"][0], teacher=share)
        else:
            out = model(batch["image"])
        parts = self.criterion(out, {"masks": batch["masks"], "heatmaps": batch["heatmaps"], "R_a": batch["R_allo"]})
        total = parts["loss"]
        scale = self.pose_scale
        if scale < 1.0:  # L is linear in L_a: remove the part of lambda_p L_a not yet ramped in
            total = total - (1.0 - scale) * self.criterion.weights["lambda_p"] * parts["L_a"]
        return {"total": total, **{k: parts[k] for k in LOSS_NAMES}}


class PoseEvaluation:
    """``evaluate(model, batch)`` of the pose task: per-sample pose metrics on GT-box ROI crops.

    The pose is lifted from the network's outputs alone (module docstring); the metrics use the
    full object model's vertices.

    Args:
        points: (N, 3) float64, the object model's vertices, mm, model frame.
        symmetric: use ADI instead of ADD (objects with symmetries).
        add_threshold: fraction of ``diameter``.
        proj_threshold: pixels.
        diameter: mm.
    """

    def __init__(
        self, points: torch.Tensor, symmetric: bool, add_threshold: float, proj_threshold: float, diameter: float
    ) -> None:
        from pymeshpose.metrics import ModelIndex

        self.points = points
        self.index = ModelIndex(points.numpy())
        self.symmetric = symmetric
        self.add_threshold = add_threshold
        self.proj_threshold = proj_threshold
        self.diameter = diameter

    def __call__(self, model: nn.Module, batch: dict) -> dict[str, torch.Tensor]:
        from pymeshpose import metrics
        from pymeshpose.geometry import rotation_angle

        out = model.predict(batch["image"])
        f64 = torch.float64
        points = self.points.to(device=batch["image"].device, dtype=f64)
        # the mask box without its speckle, as PoseEstimator.predict measures it
        diagonal = mask_box_diagonal(out["mask"].to(f64), min_fraction=MASK_MIN_FRACTION)
        R, t = lift_from_mask_box(out["R_a"].to(f64), out["centroid"].to(f64), diagonal, batch["K_roi"].to(f64), points)
        # the metrics run in the C++ core, on host float64 arrays
        R, t = R.cpu(), t.cpu()
        R_gt, t_gt, K = (batch[k].detach().cpu().to(f64) for k in ("R", "t", "K"))
        err = torch.from_numpy(np.atleast_1d(metrics.add_s(self.index, R_gt, t_gt, R, t, self.symmetric)))
        proj = torch.from_numpy(np.atleast_1d(metrics.proj2d(self.index, K, R_gt, t_gt, R, t)))
        sym = batch["symmetries"].detach().cpu().to(f64)  # (B, S, 3, 3), identity first
        rot = rotation_angle(R.unsqueeze(1), R_gt.unsqueeze(1) @ sym).amin(1)
        return {
            "add_recall": (err < self.add_threshold * self.diameter).to(f64),
            "proj_recall": (proj < self.proj_threshold).to(f64),
            "rot_err_deg": rot * (180.0 / math.pi),
            "add_mm": err,
        }


def build_task(config: TrainConfig) -> TrainTask:
    """The pose network, its data and loss for the config's object (model initialised from ``seed``).

    Training crops: :class:`pymeshpose.data.crops.RoiDataset` of ``split`` with ROI jitter and (if
    ``augment``) photometric augmentation. Validation crops: ``val_split``, or the images
    :func:`split_by_image` holds out of ``split``; GT boxes, no jitter, no augmentation.
    """
    from pymeshpose.data.augment import make_augment
    from pymeshpose.data.bop import BopDataset
    from pymeshpose.data.crops import RoiDataset
    from pymeshpose.data.objects import ObjectModel
    from pymeshpose.graph import mesh_edges
    from pymeshpose.models.factory import build_hierarchy, build_network
    from pymeshpose.models.losses import MeshPoseLoss

    root = Path(config.bop_root) / config.dataset
    obj = ObjectModel.from_bop(root / "models", config.obj_id)
    hierarchy = build_hierarchy(obj, config)
    if config.val_split is None:
        keys = BopDataset(config.bop_root, config.dataset, config.split, obj_ids=[config.obj_id]).image_keys
        held = split_by_image(keys, config.val_fraction, config.seed)
        train_images = [k for k, h in zip(keys, held) if not h]
        val_images = [k for k, h in zip(keys, held) if h]
        val_split = config.split
    else:
        train_images = val_images = None
        val_split = config.val_split
    common = dict(size=config.roi_size, pad=config.roi_pad, hierarchy=hierarchy, seed=config.seed, mask=config.mask)
    train_set = RoiDataset(
        config.bop_root,
        config.dataset,
        config.split,
        config.obj_id,
        train=True,
        shift=config.roi_shift,
        scale=config.roi_scale,
        augment=make_augment(config.augment_recipe) if config.augment else None,
        images=train_images,
        **common,
    )
    val_set = None
    if val_images is None or val_images:
        try:
            val_set = RoiDataset(
                config.bop_root, config.dataset, val_split, config.obj_id, train=False, images=val_images, **common
            )
        except FileNotFoundError:
            # a split without mask files (e.g. LM-O's real test images): render the GT masks
            val_set = RoiDataset(
                config.bop_root,
                config.dataset,
                val_split,
                config.obj_id,
                train=False,
                images=val_images,
                mask_source="render",
                **common,
            )
    if len(train_set) == 0:
        raise DatasetError(f"{root / config.split}: no training sample of object {config.obj_id}")

    torch.manual_seed(config.seed)
    model, _ = build_network(obj, config, hierarchy)
    # the loss adds the identity itself; obj.symmetries lists it first
    symmetries = torch.from_numpy(np.array(obj.symmetries[1:])).float() if obj.is_symmetric else None
    criterion = MeshPoseLoss(
        hierarchy.vertices[0].float(),
        mesh_edges(hierarchy.faces[0], hierarchy.num_vertices[0]),
        obj.diameter,
        symmetries=symmetries,
        lambda_s=config.lambda_s,
        lambda_g=config.lambda_g,
        lambda_p=config.lambda_p,
        lambda_v=config.lambda_v,
        lambda_e=config.lambda_e,
        lambda_l=config.lambda_l,
        lambda_m=config.lambda_m,
        lambda_c=config.lambda_c,
        lambda_r=config.lambda_r,
    )
    evaluation = PoseEvaluation(
        torch.from_numpy(np.array(obj.vertices)),
        obj.is_symmetric,
        config.add_threshold,
        config.proj_threshold,
        obj.diameter,
    )
    return TrainTask(
        model=model,
        train_set=train_set,
        losses=PoseLosses(criterion, config.pose_warmup, config.teacher_forcing),
        val_set=val_set,
        evaluate=evaluation,
        obj_id=config.obj_id,
        fingerprint=hierarchy.key,
        best_metric="val_add_recall",
        best_higher=True,
        best_tiebreak=(("val_proj_recall", True), ("val_rot_err_deg", False)),
    )
