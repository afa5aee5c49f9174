"""Training the 2D detector (:class:`pymeshpose.models.detector.CenterNetDetector`) on a BOP split.

``pymeshpose train --detector`` runs :func:`train_detector`: the same resumable, distributed loop as
the pose network (:func:`pymeshpose.train.loop.fit`: checkpoints, logs, ``--resume``), on full
images of a (synthetic) BOP split, for one or several objects. Besides last.pt and best.pt, the run
folder gets ``detector.pt``, the best epoch's weights in the form
:meth:`pymeshpose.PoseEstimator.load` takes (``detector="RUN_DIR/detector.pt"``).

Data: every image of the split holding a selected object; its targets are the visible boxes
(``bbox_visib`` of scene_gt_info.json) of the instances at least ``min_visib_fract`` visible.
The image is resized to the network's input size as :meth:`CenterNetDetector.detect` resizes it
(bilinear), then (training, ``augment``) photometrically augmented
(:class:`pymeshpose.data.augment.Augment`: hue, saturation, exposure, blur, noise).

Validation (held-out images, no augmentation): the detections above ``score_threshold`` are
matched greedily, by decreasing score, to unmatched ground-truth boxes of the same object with
IoU >= ``iou_threshold``:

    recall     matched ground-truth boxes / ground-truth boxes
    precision  matched detections / detections
    f1         2 recall precision / (recall + precision); best.pt maximises it (ties: recall)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pymeshpose.geometry.boxes import bop_to_corners
from pymeshpose.models.detector import DEFAULT_HEAD_CHANNELS, DEFAULT_WIDTHS
from pymeshpose.train import distributed as D
from pymeshpose.train.config import (
    check_augment_recipe,
    check_field_types,
    check_runtime,
    check_signs,
    field_types,
    read_config_json,
    training_differences,
)
from pymeshpose.train.loop import FitResult, TrainTask, fit

#: Ground-truth boxes per image kept for validation (padded to this many, so batches stack).
MAX_BOXES = 64


@dataclass(frozen=True)
class DetectorConfig:
    """Everything a detector training run depends on (saved in every checkpoint and config.json).

    Attributes:
        bop_root, dataset, split, val_split, val_fraction: as :class:`pymeshpose.train.TrainConfig`'s.
        obj_ids: the objects to detect (class order); empty: every object annotated in the split
            (resolved by :func:`train_detector` before the run starts, and saved resolved).
        epochs, batch_size, lr, weight_decay, lr_step, lr_gamma, grad_clip: the optimisation
            (Adam), as for the pose network.
        input_width, input_height: the network's input size (multiples of 8; images are resized).
        widths, head_channels: the network's channels at strides 2, 4, 8, 16, 32 and of its fused
            stride-8 map and heads (:class:`pymeshpose.models.detector.CenterNetDetector`).
        min_visib_fract: instances less visible than this are not targets.
        augment: photometric augmentation of the training images.
        augment_recipe: which one, as :class:`pymeshpose.train.TrainConfig`'s (default ``"basic"``: on
            the real LM-O images it found 27% of the targets after 8 epochs, the strong one 14%).
        score_threshold, iou_threshold: of the validation's matching (module docstring).
        seed, checkpoint_every, val_every, device, workers, progress: as for the pose network.
    """

    bop_root: str = "."
    dataset: str = "lmo"
    obj_ids: tuple[int, ...] = ()
    split: str = "train_synth"
    val_split: str | None = None
    val_fraction: float = 0.1
    epochs: int = 30
    batch_size: int = 8
    lr: float = 1e-3
    weight_decay: float = 0.0
    lr_step: int = 0
    lr_gamma: float = 0.1
    grad_clip: float = 0.0
    input_width: int = 320
    input_height: int = 240
    widths: tuple[int, ...] = DEFAULT_WIDTHS
    head_channels: int = DEFAULT_HEAD_CHANNELS
    min_visib_fract: float = 0.1
    augment: bool = True
    augment_recipe: str = "basic"
    score_threshold: float = 0.3
    iou_threshold: float = 0.5
    seed: int = 0
    checkpoint_every: int = 0
    val_every: int = 1
    device: str = "cpu"
    workers: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        ids = self.obj_ids
        if isinstance(ids, (list, tuple)) and all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
            object.__setattr__(self, "obj_ids", tuple(int(i) for i in ids))
        else:
            raise TypeError(f"obj_ids: expected a sequence of integers, got {ids!r}")
        if len(set(self.obj_ids)) != len(self.obj_ids) or any(i < 0 for i in self.obj_ids):
            raise ValueError(f"obj_ids: expected distinct ids >= 0, got {list(self.obj_ids)}")
        widths = self.widths
        if not (
            isinstance(widths, (list, tuple))
            and len(widths) == 5
            and all(isinstance(w, int) and not isinstance(w, bool) and w > 0 for w in widths)
        ):
            raise ValueError(f"widths: expected 5 positive channel counts (strides 2..32), got {widths!r}")
        object.__setattr__(self, "widths", tuple(int(w) for w in widths))
        check_field_types(self, _TYPES)
        check_signs(
            self,
            positive=("epochs", "batch_size", "lr", "val_every", "head_channels"),
            non_negative=("weight_decay", "lr_step", "lr_gamma", "grad_clip", "checkpoint_every", "workers", "seed"),
        )
        for name in ("input_width", "input_height"):
            if getattr(self, name) <= 0 or getattr(self, name) % 8:
                raise ValueError(f"{name}: expected a positive multiple of 8, got {getattr(self, name)!r}")
        for name in ("min_visib_fract", "score_threshold", "iou_threshold"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: expected a value in [0, 1], got {getattr(self, name)!r}")
        check_runtime(self)
        check_augment_recipe(self)

    @property
    def input_size(self) -> tuple[int, int]:
        """(width, height) of the network's input."""
        return self.input_width, self.input_height

    def to_dict(self) -> dict[str, Any]:
        """A plain dict (JSON and weights_only safe); ``kind`` tells it from a pose config."""
        d = dataclasses.asdict(self)
        d["obj_ids"] = list(self.obj_ids)
        return {"kind": "detector", **d}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DetectorConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError, missing keys take defaults."""
        if not isinstance(d, Mapping):
            raise TypeError(f"config: expected a mapping, got {type(d).__name__}")
        d = dict(d)
        if d.pop("kind", "detector") != "detector":
            raise ValueError("config: not a detector configuration (kind is not 'detector')")
        unknown = sorted(set(d) - set(_TYPES) - {"obj_ids"})
        if unknown:
            raise ValueError(f"config: unknown field(s) {', '.join(unknown)}")
        for key in ("obj_ids", "widths"):
            if isinstance(d.get(key), list):
                d[key] = tuple(d[key])
        return cls(**d)

    def replace(self, **changes: Any) -> DetectorConfig:
        """A copy with some fields changed (validated like a new config)."""
        return dataclasses.replace(self, **changes)

    def training_differences(self, other: DetectorConfig) -> list[str]:
        """Names of the fields, other than the runtime ones, whose values differ from ``other``'s."""
        return training_differences(self, other)


_TYPES: dict[str, type] = field_types(DetectorConfig)


def load_detector_config(path: str | Path) -> DetectorConfig:
    """Reads RUN_DIR/config.json of a detector run."""
    return DetectorConfig.from_dict(read_config_json(path))


def resize_for_detector(image: np.ndarray, input_size: tuple[int, int]) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (3, h_in, w_in) float in [0, 1], resized exactly as
    :meth:`CenterNetDetector.detect` resizes its input (bilinear, half-pixel centres, no antialias)."""
    x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    if (image.shape[1], image.shape[0]) != tuple(input_size):
        x = F.interpolate(x[None], size=(input_size[1], input_size[0]), mode="bilinear", align_corners=False)[0]
    return x


class DetectionImages(torch.utils.data.Dataset):
    """Full images of a BOP split with the detector's targets (module docstring).

    Item: dict with "image" (3, h_in, w_in) float, the :func:`detector_targets` "heatmap", "size",
    "offset" and "mask", "gt_boxes" (MAX_BOXES, 4) float64 image pixels and "gt_labels"
    (MAX_BOXES,) int64 object ids (-1: padding), "stride" (2,) image pixels per feature cell.

    Args:
        bop_root, dataset, split: the BOP split.
        obj_ids: the detector's objects, in class order.
        input_size: (width, height) of the network's input.
        images: (scene_id, im_id) keys to use; None: every image holding a selected object.
        augment: an :class:`pymeshpose.data.augment.Augment` (training) or None.
        min_visib_fract: less visible instances are not targets.
    """

    def __init__(
        self,
        bop_root,
        dataset: str,
        split: str,
        obj_ids: Sequence[int],
        input_size: tuple[int, int],
        images: Sequence[tuple[int, int]] | None = None,
        augment=None,
        min_visib_fract: float = 0.1,
    ):
        from pymeshpose.data.bop import BopDataset

        self.obj_ids = tuple(int(i) for i in obj_ids)
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.bop = BopDataset(bop_root, dataset, split, obj_ids=self.obj_ids)
        self.keys = list(self.bop.image_keys if images is None else images)
        self.augment = augment
        self.min_visib_fract = float(min_visib_fract)

    def __len__(self) -> int:
        return len(self.keys)

    def boxes(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The target boxes (N, 4) (x0, y0, x1, y1) pixels and their object ids (N,) of image ``index``."""
        return self._boxes_of(self.bop.image(*self.keys[index]))

    def _boxes_of(self, img, with_inst_ids: bool = False):
        boxes, ids, inst_ids = [], [], []
        for inst in img.instances:
            if inst.obj_id not in self.obj_ids or inst.bbox_visib is None:
                continue
            if inst.bbox_visib[2] <= 0 or inst.bbox_visib[3] <= 0:
                continue
            if inst.visib_fract is not None and inst.visib_fract < self.min_visib_fract:
                continue
            boxes.append(bop_to_corners(inst.bbox_visib))
            ids.append(inst.obj_id)
            inst_ids.append(inst.inst_id)
        out = np.array(boxes, dtype=np.float64).reshape(-1, 4), np.array(ids, dtype=np.int64)
        return (*out, np.array(inst_ids, dtype=np.int64)) if with_inst_ids else out

    def sample(self, index: int, rng: np.random.Generator | None) -> dict[str, torch.Tensor]:
        """Item ``index``; augmented with ``rng`` when the dataset has an augmentation."""
        from pymeshpose.models.detector import detector_targets

        img = self.bop.image(*self.keys[index])
        image = img.image
        height, width = image.shape[:2]
        x = resize_for_detector(image, self.input_size)
        if self.augment is not None and rng is not None:
            x = torch.from_numpy(self.augment(x.permute(1, 2, 0).numpy(), rng)).permute(2, 0, 1).contiguous()
        boxes, ids = self._boxes_of(img)
        feature = (self.input_size[1] // 8, self.input_size[0] // 8)
        stride = (width / feature[1], height / feature[0])
        targets = detector_targets(
            torch.from_numpy(boxes).float(), torch.from_numpy(ids), self.obj_ids, feature, stride
        )
        gt_boxes = np.zeros((MAX_BOXES, 4))
        gt_labels = np.full(MAX_BOXES, -1, dtype=np.int64)
        n = min(len(ids), MAX_BOXES)
        gt_boxes[:n], gt_labels[:n] = boxes[:n], ids[:n]
        return {
            "image": x.float(),
            **targets,
            "gt_boxes": torch.from_numpy(gt_boxes),
            "gt_labels": torch.from_numpy(gt_labels),
            "stride": torch.tensor(stride, dtype=torch.float64),
        }

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return self.sample(index, None)


class DetectorLosses(nn.Module):
    """``losses(model, batch)`` of the detector task: :func:`detector_loss` (focal + L1 size + L1 offset)."""

    def forward(self, model: nn.Module, batch: dict) -> dict[str, torch.Tensor]:
        from pymeshpose.models.detector import detector_loss

        parts = detector_loss(model(batch["image"]), batch)
        return {"total": parts["loss"], "heatmap": parts["heatmap"], "size": parts["size"], "offset": parts["offset"]}


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, M) IoU of (N, 4) and (M, 4) boxes (x0, y0, x1, y1) in continuous pixel coordinates."""
    lo = torch.maximum(a[:, None, :2], b[None, :, :2])
    hi = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (hi - lo).clamp(min=0).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return torch.where(union > 0, inter / union.clamp(min=1e-12), torch.zeros_like(inter))


def match_detections(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    labels: torch.Tensor,
    gt_boxes: torch.Tensor,
    gt_labels: torch.Tensor,
    iou_threshold: float = 0.5,
) -> torch.Tensor:
    """Greedy matching: (N,) bool, which detections match a ground-truth box.

    By decreasing score, each detection takes the unmatched ground-truth box of its object with the
    highest IoU, if that IoU is >= ``iou_threshold``.
    """
    matched = torch.zeros(len(boxes), dtype=torch.bool)
    if len(boxes) == 0 or len(gt_boxes) == 0:
        return matched
    iou = box_iou(boxes.double(), gt_boxes.double())
    iou = torch.where(labels[:, None] == gt_labels[None, :], iou, torch.full_like(iou, -1.0))
    taken = torch.zeros(len(gt_boxes), dtype=torch.bool)
    for d in torch.argsort(scores, descending=True).tolist():
        cand = torch.where(taken, torch.full_like(iou[d], -1.0), iou[d])
        g = int(torch.argmax(cand))
        if cand[g] >= iou_threshold:
            matched[d] = True
            taken[g] = True
    return matched


class DetectorEvaluation:
    """``evaluate(model, batch)`` of the detector task: per image, the counts of matched boxes
    ("tp"), ground-truth boxes ("gt") and detections ("det"); :func:`detection_summary` turns their
    means into recall, precision and F1."""

    def __init__(self, score_threshold: float = 0.3, iou_threshold: float = 0.5, k: int = 20):
        self.score_threshold = float(score_threshold)
        self.iou_threshold = float(iou_threshold)
        self.k = int(k)

    def __call__(self, model: nn.Module, batch: dict) -> dict[str, torch.Tensor]:
        from pymeshpose.models.detector import decode_detections

        out = model(batch["image"])
        tp, gt, det = [], [], []
        for i in range(batch["image"].shape[0]):
            stride = tuple(float(s) for s in batch["stride"][i])
            found = decode_detections(
                out["heatmap"][i : i + 1],
                out["size"][i : i + 1],
                out["offset"][i : i + 1],
                model.object_ids,
                stride,
                self.k,
                self.score_threshold,
            )[0]
            keep = batch["gt_labels"][i] >= 0
            gt_boxes, gt_labels = batch["gt_boxes"][i][keep].cpu(), batch["gt_labels"][i][keep].cpu()
            hit = match_detections(
                found.boxes.cpu(), found.scores.cpu(), found.obj_ids.cpu(), gt_boxes, gt_labels, self.iou_threshold
            )
            tp.append(float(hit.sum()))
            gt.append(float(len(gt_labels)))
            det.append(float(len(hit)))
        f64 = torch.float64
        return {
            "tp": torch.tensor(tp, dtype=f64),
            "gt": torch.tensor(gt, dtype=f64),
            "det": torch.tensor(det, dtype=f64),
        }


def detection_summary(row: Mapping[str, Any]) -> dict[str, float]:
    """Recall, precision and F1 from a log row's ``val_tp``, ``val_gt`` and ``val_det`` (means per image)."""
    if "val_tp" not in row:
        return {}
    tp, gt, det = row["val_tp"], row["val_gt"], row["val_det"]
    recall = tp / gt if gt > 0 else 0.0
    precision = tp / det if det > 0 else 0.0
    f1 = 2 * recall * precision / (recall + precision) if recall + precision > 0 else 0.0
    return {"val_recall": recall, "val_precision": precision, "val_f1": f1}


def split_objects(config: DetectorConfig) -> tuple[int, ...]:
    """The config's obj_ids, or every object annotated in its training split when empty."""
    if config.obj_ids:
        return config.obj_ids
    from pymeshpose.data.bop import BopDataset

    ds = BopDataset(config.bop_root, config.dataset, config.split)
    return tuple(sorted({int(ds[i].obj_id) for i in range(len(ds))}))


def build_detector_task(config: DetectorConfig) -> TrainTask:
    """The detector (initialised from ``seed``), its data, loss and validation for the config."""
    from pymeshpose.data.augment import make_augment
    from pymeshpose.data.bop import BopDataset
    from pymeshpose.models.detector import CenterNetDetector
    from pymeshpose.train.task import split_by_image

    if not config.obj_ids:
        raise ValueError("obj_ids: expected the detector's objects (train_detector resolves an empty list)")
    if config.val_split is None:
        keys = list(BopDataset(config.bop_root, config.dataset, config.split, obj_ids=config.obj_ids).image_keys)
        held = split_by_image(keys, config.val_fraction, config.seed)
        train_keys = [k for k, h in zip(keys, held) if not h]
        val_keys, val_split = [k for k, h in zip(keys, held) if h], config.split
    else:
        train_keys, val_keys, val_split = None, None, config.val_split
    common = dict(obj_ids=config.obj_ids, input_size=config.input_size, min_visib_fract=config.min_visib_fract)
    train_set = DetectionImages(
        config.bop_root,
        config.dataset,
        config.split,
        images=train_keys,
        augment=make_augment(config.augment_recipe) if config.augment else None,
        **common,
    )
    val_set = None
    if val_keys is None or val_keys:
        val_set = DetectionImages(config.bop_root, config.dataset, val_split, images=val_keys, **common)
    torch.manual_seed(config.seed)
    model = CenterNetDetector(
        config.obj_ids, input_size=config.input_size, widths=config.widths, head_channels=config.head_channels
    )
    # the config check of a resume names any other difference (objects, input size)
    fingerprint = "detector"
    return TrainTask(
        model=model,
        train_set=train_set,
        losses=DetectorLosses(),
        val_set=val_set,
        evaluate=DetectorEvaluation(config.score_threshold, config.iou_threshold),
        obj_id=config.obj_ids[0],
        fingerprint=fingerprint,
        best_metric="val_f1",
        best_higher=True,
        best_tiebreak=(("val_recall", True),),
        summarize=detection_summary,
    )


def train_detector(config: DetectorConfig, run_dir: str | Path, *, resume: bool = False) -> FitResult:
    """Trains the detector as ``config`` says; writes the run folder and ``RUN_DIR/detector.pt``.

    Raises:
        DatasetError: the dataset or a split is missing, or no image holds a selected object.
        CheckpointError, FileExistsError: as :func:`pymeshpose.train.train`.
    """
    from pymeshpose.train.task import DatasetError

    root = Path(config.bop_root) / config.dataset
    for split in (config.split, config.val_split):
        if split is not None and not (root / split).is_dir():
            raise DatasetError(f"split not found: {root / split} (check --bop-root, --dataset and --split)")
    if not config.obj_ids:
        config = config.replace(obj_ids=split_objects(config))
        if not config.obj_ids:
            raise DatasetError(f"{root / config.split}: no annotated object")
    ctx = D.init_distributed(config.device)
    try:
        task = build_detector_task(config)
        if len(task.train_set) == 0:
            raise DatasetError(f"{root / config.split}: no image of objects {list(config.obj_ids)}")
        result = fit(task, config, run_dir, resume=resume, ctx=ctx)
        if ctx.is_main:
            export_detector(Path(run_dir) / "best.pt", Path(run_dir) / "detector.pt")
        return result
    finally:
        D.shutdown(ctx)


def export_detector(checkpoint: str | Path, out: str | Path) -> None:
    """Writes the detector of a training checkpoint as the ``{"detector": {...}}`` file that
    :meth:`pymeshpose.PoseEstimator.load` takes (``detector=out``), atomically."""
    from pymeshpose._io import atomic_write
    from pymeshpose.train.checkpoint import CheckpointError, load_checkpoint

    state = load_checkpoint(checkpoint)
    try:
        config = DetectorConfig.from_dict(state["config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{checkpoint}: not a detector run ({e})") from None
    entry = {
        "object_ids": list(config.obj_ids),
        "input_size": list(config.input_size),
        "widths": list(config.widths),
        "head_channels": int(config.head_channels),
        "state_dict": state["model"],
        "epoch": int(state["epoch"]),
    }
    atomic_write(out, lambda f: torch.save({"detector": entry}, f), durable=True)


@torch.no_grad()
def evaluate_detector(
    detector,
    bop_root,
    dataset: str,
    split: str = "test",
    *,
    targets=None,
    score_threshold: float = 0.3,
    iou_threshold: float = 0.5,
    k: int = 20,
    min_visib_fract: float = 0.1,
    max_images: int | None = None,
) -> dict[str, Any]:
    """Recall and precision of a detector on the full images of a BOP split, per object.

    Each image goes through :meth:`CenterNetDetector.detect` (what ``PoseEstimator.predict`` runs).
    The ground truth is, with ``targets`` None, the visible boxes of the instances at least
    ``min_visib_fract`` visible; with ``targets`` ("bop19": the dataset's test_targets_bop19.json,
    or a targets file), the visible boxes of the targets. The detections are matched to them as in
    validation (module docstring); a detection left unmatched that matches an annotated instance
    which is not a target (too little of it visible) is ignored, neither right nor wrong, as BOP
    ignores estimates of such instances; any other unmatched detection counts against precision.

    Returns:
        {"objects": {obj_id: {"gt", "det", "tp", "recall", "precision"}}, "all": {...}, "images": n,
        "targets": "bop19" | path | None}.
    """
    from pymeshpose.data.bop import BopDataset

    ids = [int(i) for i in detector.object_ids.tolist()]
    ds = DetectionImages(
        bop_root,
        dataset,
        split,
        ids,
        detector.input_size,
        min_visib_fract=0.0 if targets is not None else min_visib_fract,
    )
    if targets is not None:
        chosen = BopDataset(bop_root, dataset, split, targets=targets, obj_ids=ids)
        wanted = {(i.scene_id, i.im_id, i.inst_id) for i in chosen}
        with_targets = set(chosen.image_keys)
        ds.keys = [k for k in ds.keys if k in with_targets]
    counts = {i: {"gt": 0, "det": 0, "tp": 0} for i in ids}
    n = len(ds) if max_images is None else min(len(ds), int(max_images))
    device = next(detector.parameters()).device
    for index in range(n):
        img = ds.bop.image(*ds.keys[index])
        x = torch.from_numpy(np.ascontiguousarray(img.image)).to(device).permute(2, 0, 1).float() / 255.0
        found = detector.detect(x, k=k, score_threshold=score_threshold)[0]
        boxes, labels, inst = ds._boxes_of(img, with_inst_ids=True)
        if targets is None:
            is_target = np.ones(len(labels), dtype=bool)
        else:
            is_target = np.array([(img.scene_id, img.im_id, int(j)) in wanted for j in inst], dtype=bool)
        found_boxes, found_scores, found_ids = found.boxes.cpu(), found.scores.cpu(), found.obj_ids.cpu()
        hit = match_detections(
            found_boxes,
            found_scores,
            found_ids,
            torch.from_numpy(boxes[is_target]),
            torch.from_numpy(labels[is_target]),
            iou_threshold,
        )
        ignored = torch.zeros_like(hit)
        if (~is_target).any() and (~hit).any():
            rest = ~hit
            ignored[rest] = match_detections(
                found_boxes[rest],
                found_scores[rest],
                found_ids[rest],
                torch.from_numpy(boxes[~is_target]),
                torch.from_numpy(labels[~is_target]),
                iou_threshold,
            )
        for o in labels[is_target].tolist():
            counts[o]["gt"] += 1
        for o, h, skip in zip(found_ids.tolist(), hit.tolist(), ignored.tolist()):
            if not skip:
                counts[o]["det"] += 1
                counts[o]["tp"] += int(h)

    def rates(c: dict) -> dict:
        return {
            **c,
            "recall": c["tp"] / c["gt"] if c["gt"] else float("nan"),
            "precision": c["tp"] / c["det"] if c["det"] else float("nan"),
        }

    total = {key: sum(c[key] for c in counts.values()) for key in ("gt", "det", "tp")}
    return {
        "objects": {o: rates(c) for o, c in counts.items()},
        "all": rates(total),
        "images": n,
        "targets": None if targets is None else str(targets),
    }
