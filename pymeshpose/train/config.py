"""The training configuration: one frozen dataclass, saved in every checkpoint and in RUN_DIR/config.json.

The paper (section 4, implementation details) gives Adam, learning rate 1e-3, batch 8, 20 epochs,
loss weights lambda_s = lambda_g = 1 and 5 for the allocentric-rotation loss (it prints it as
"lambda_l = 5.0"; the only weight left in L = lambda_s L_s + lambda_g L_g + lambda_p L_a is
lambda_p), lambda_v = lambda_e = lambda_l = 1 inside L_g. On CPU training from synthetic images
those settings fail (docs/usage.md, training notes). The defaults here are the recipe measured on
five LM-O objects from 1600 synthetic images each: Adam at 3e-4, x0.3 every 25 epochs (75 epochs),
lambda_m = 1000 (the mask BCE is a per-pixel mean, the centroid loss a per-pixel sum),
lambda_p = 0.5 ramped in over 2 epochs, an auxiliary rotation head on the GraphCNN's latent vector
(lambda_r = 1), the ground-truth mask and heatmap handed over to the localizer's over the first 10
epochs (teacher forcing), and the strong sim-to-real augmentation. At 1e-3 without the head and
teacher forcing the ape trained about as well, the duck stayed at the mean shape.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

from pymeshpose.geometry.boxes import ROI_PAD
from pymeshpose.metrics.accuracy import ADD_DIAMETER_FRACTION, PROJ2D_THRESHOLD_PX

# Fields that describe where and how a run executes rather than what it trains: a resumed run may
# change them (a longer schedule, another machine, a moved dataset) without changing the model.
RUNTIME_FIELDS = frozenset({"bop_root", "epochs", "device", "workers", "checkpoint_every", "val_every", "progress"})


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on.

    Attributes:
        bop_root: folder holding BOP datasets (``<bop_root>/<dataset>/...``).
        dataset: BOP dataset name, e.g. ``"lmo"``.
        obj_id: BOP object id to train for (one network per object, as in the paper).
        split: training split folder, e.g. ``"train_synth"``.
        val_split: validation split folder; None takes ``val_fraction`` of the training split's
            images, chosen deterministically by image id from ``seed``.
        val_fraction: fraction of the training images held out for validation when ``val_split``
            is None, in [0, 1); 0 disables validation.
        epochs: number of passes over the training set.
        batch_size: samples per optimiser step, summed over all processes of a distributed run.
        lr: Adam learning rate.
        weight_decay: Adam's L2 penalty.
        lr_step, lr_gamma: the learning rate of epoch e (from 0) is lr * lr_gamma ** (e // lr_step);
            lr_step = 0 keeps it constant (the paper gives only the initial rate).
        grad_clip: maximum global gradient norm; 0 disables clipping.
        lambda_s, lambda_g, lambda_p: weights of the localisation, mesh and rotation losses,
            L = lambda_s L_s + lambda_g L_g + lambda_p L_a.
        pose_warmup: epochs over which the weight of L_a ramps linearly from 0 to lambda_p (per
            step). From random weights the reconstructed mesh is far from rigid and L_a's gradient
            through Procrustes swamps the mesh losses' (15x at step 0): with the full weight from
            the first step the network on LM-O's ape stayed at ~95 degrees of rotation error for 12
            epochs, while the mesh losses alone bring it down within a few. 0: no ramp (paper).
        teacher_forcing: epochs over which the GraphCNN's mask and heatmap input hands over
            linearly (per step) from the ground truth to the localizer's predictions: at progress p
            epochs it sees ``a * gt + (1 - a) * predicted`` with a = max(0, 1 - p / teacher_forcing).
            From random weights the localizer's outputs are noise, and the GraphCNN has to learn
            the rotation from them. 0: the predictions from the start (paper).
        lambda_m, lambda_c: mask and centroid weights inside L_s.
        lambda_v, lambda_e, lambda_l: vertex, edge and Laplacian weights inside L_g.
        lambda_r: weight of L_r, the rotation loss of an auxiliary linear head on the GraphCNN's
            latent vector (:class:`pymeshpose.models.graphcnn.GraphCNN`, ``rotation_head``); > 0
            adds the head to the network. Not ramped by ``pose_warmup``.
        roi_size: side of the square ROI crop fed to the network, pixels.
        mesh_vertices: vertices of the finest mesh-hierarchy level, the mesh the network
            reconstructs (:func:`pymeshpose.geometry.hierarchy.build_mesh_hierarchy`).
        mesh_levels: number of hierarchy levels (the GraphCNN upsamples from the coarsest).
        mesh_factor: vertex ratio between consecutive levels.
        roi_pad: the ROI's side as a multiple of the box's longer side
            (:func:`pymeshpose.geometry.boxes.square_roi`); inference reads it from the checkpoint.
        roi_shift, roi_scale: the training crops' ROI jitter (:func:`pymeshpose.data.crops.jitter_roi`):
            the largest centre shift as a fraction of the ROI's side, and the largest log2 change of
            the side. At test time the ROI comes from a detector's box, whose error the jitter has
            to cover: the shipped LM-O detector's boxes on the real images are off by more than
            0.1 of the ROI side in 25% of the matches and by more than 2^0.25 in size in 37%.
        augment: photometric augmentation of the training crops.
        augment_recipe: which one (:func:`pymeshpose.data.augment.make_augment`): ``"strong"``
            (the GDR-Net / CosyPose sim-to-real recipe; default) or ``"basic"`` (the paper's HSV
            jitter, blur and noise). On the real LM-O images the ape trained with the strong
            recipe doubled its 2D projection recall over the basic one (docs/benchmarks.md). A
            saved config without this field is from before the choice existed: it reads as basic.
        mask: the localizer's mask target: ``"visib"`` (the visible part, what the image shows; the
            paper's and the default) or ``"full"`` (the whole silhouette, occluded parts included).
            The lifting takes the distance from the predicted mask's box, so a visible mask of an
            occluded object gives too far a pose; a full mask asks the network to complete the
            silhouette instead. Inference is the same for both.
        add_threshold: ADD(-S) correctness threshold as a fraction of the object diameter.
        proj_threshold: 2D projection correctness threshold, pixels.
        seed: seeds model initialisation, data order, augmentation and the validation split.
        checkpoint_every: also write last.pt every this many optimiser steps; 0: once per epoch.
        val_every: validate every this many epochs (and always after the last one).
        device: ``"cpu"`` or ``"cuda"``.
        workers: data-loading worker processes per training process.
        progress: show a progress bar (rank 0 only).
    """

    bop_root: str = "."
    dataset: str = "lmo"
    obj_id: int = 1
    split: str = "train_synth"
    val_split: str | None = None
    val_fraction: float = 0.1
    epochs: int = 75
    batch_size: int = 8
    lr: float = 3e-4
    weight_decay: float = 0.0
    lr_step: int = 25
    lr_gamma: float = 0.3
    grad_clip: float = 0.0
    lambda_s: float = 1.0
    lambda_g: float = 1.0
    lambda_p: float = 0.5
    lambda_m: float = 1000.0
    lambda_c: float = 1.0
    pose_warmup: float = 2.0
    teacher_forcing: float = 10.0
    lambda_v: float = 1.0
    lambda_e: float = 1.0
    lambda_l: float = 1.0
    lambda_r: float = 1.0
    roi_size: int = 128
    mesh_vertices: int = 1000
    mesh_levels: int = 3
    mesh_factor: int = 4
    roi_pad: float = ROI_PAD
    roi_shift: float = 0.1
    roi_scale: float = 0.25
    augment: bool = True
    augment_recipe: str = "strong"
    mask: str = "visib"
    add_threshold: float = ADD_DIAMETER_FRACTION
    proj_threshold: float = PROJ2D_THRESHOLD_PX
    seed: int = 0
    checkpoint_every: int = 0
    val_every: int = 1
    device: str = "cpu"
    workers: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        check_field_types(self, _TYPES)
        check_signs(
            self,
            positive=("epochs", "batch_size", "roi_size", "lr", "mesh_levels", "val_every", "roi_pad"),
            non_negative=(
                "weight_decay",
                "lr_step",
                "lr_gamma",
                "grad_clip",
                "checkpoint_every",
                "workers",
                "obj_id",
                "lambda_s",
                "lambda_g",
                "lambda_p",
                "lambda_m",
                "lambda_c",
                "lambda_v",
                "lambda_e",
                "lambda_l",
                "lambda_r",
                "pose_warmup",
                "teacher_forcing",
                "roi_shift",
                "roi_scale",
                "add_threshold",
                "proj_threshold",
                "seed",
            ),
        )
        if self.mesh_vertices < 4 or self.mesh_factor < 2:
            raise ValueError(
                f"mesh_vertices, mesh_factor: expected >= 4 and >= 2, got {self.mesh_vertices}, {self.mesh_factor}"
            )
        if self.mesh_vertices / self.mesh_factor ** (self.mesh_levels - 1) < 4:
            raise ValueError(
                f"mesh_levels: the coarsest of {self.mesh_levels} levels would have "
                f"{self.mesh_vertices} / {self.mesh_factor}^{self.mesh_levels - 1} < 4 vertices"
            )
        for name in ("roi_pad", "roi_shift", "roi_scale"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}: expected a finite number, got {getattr(self, name)!r}")
        check_runtime(self)
        check_augment_recipe(self)
        if self.mask not in ("visib", "full"):
            raise ValueError(f"mask: expected 'visib' or 'full', got {self.mask!r}")

    def to_dict(self) -> dict[str, Any]:
        """The config as a plain dict of str, int, float, bool and None (JSON and weights_only safe)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TrainConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError, missing keys take defaults."""
        if not isinstance(d, Mapping):
            raise TypeError(f"config: expected a mapping, got {type(d).__name__}")
        unknown = sorted(set(d) - set(_TYPES))
        if unknown:
            raise ValueError(f"config: unknown field(s) {', '.join(unknown)}")
        d = dict(d)
        d.setdefault("augment_recipe", "basic")  # the only recipe of the configs that lack the field
        # configs from before these fields trained without the head and without teacher forcing
        d.setdefault("lambda_r", 0.0)
        d.setdefault("teacher_forcing", 0.0)
        return cls(**d)

    def replace(self, **changes: Any) -> "TrainConfig":
        """A copy with some fields changed (validated like a new config)."""
        return dataclasses.replace(self, **changes)

    def training_differences(self, other: "TrainConfig") -> list[str]:
        """Names of the fields, other than the runtime ones, whose values differ from ``other``'s."""
        return training_differences(self, other)


def save_config(config: TrainConfig, path: str | Path) -> None:
    """Writes the config as JSON, atomically (temporary file in the same folder, then rename)."""
    from pymeshpose._io import atomic_write_text

    atomic_write_text(path, json.dumps(config.to_dict(), indent=1) + "\n")


def load_config(path: str | Path) -> TrainConfig:
    """Reads a config written by :func:`save_config`."""
    return TrainConfig.from_dict(read_config_json(path))


def read_config_json(path: str | Path) -> dict[str, Any]:
    """The JSON object of a config file (RUN_DIR/config.json); ValueError naming the file otherwise."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable config file ({e})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(d).__name__}")
    return d


# -- validation shared by the run configurations (TrainConfig, the detector's DetectorConfig) ----


def field_types(cls) -> dict[str, type]:
    """{field: the type its values must have} of a config dataclass (``str | None`` -> str; other
    annotations, e.g. tuples, -> object: checked by the class itself)."""
    names = {"str": str, "int": int, "float": float, "bool": bool, "str | None": str}
    return {f.name: names.get(f.type, object) for f in fields(cls)}


def check_field_types(config, types: Mapping[str, type]) -> None:
    """Type-checks a frozen config's fields (ints given for floats become floats; floats must be
    finite; ``val_split`` may be None); TypeError / ValueError naming the field."""
    for f in fields(config):
        value, expected = getattr(config, f.name), types[f.name]
        if expected is object:
            continue
        if expected is float and _is_int(value):
            value = float(value)
            object.__setattr__(config, f.name, value)
        if value is None and f.name == "val_split":
            continue
        if not _has_type(value, expected):
            raise TypeError(f"{f.name}: expected {expected.__name__}, got {type(value).__name__} {value!r}")
        if expected is float and not math.isfinite(value):
            raise ValueError(f"{f.name}: expected a finite number, got {value!r}")


def check_signs(config, positive=(), non_negative=()) -> None:
    """ValueError naming the first field of ``positive`` that is <= 0 or of ``non_negative`` < 0."""
    for name in positive:
        if getattr(config, name) <= 0:
            raise ValueError(f"{name}: expected a value > 0, got {getattr(config, name)!r}")
    for name in non_negative:
        if getattr(config, name) < 0:
            raise ValueError(f"{name}: expected a value >= 0, got {getattr(config, name)!r}")


def check_runtime(config) -> None:
    """The fields every run configuration shares: ``val_fraction`` in [0, 1), ``device``."""
    if not 0.0 <= config.val_fraction < 1.0:
        raise ValueError(f"val_fraction: expected a value in [0, 1), got {config.val_fraction!r}")
    if config.device.split(":")[0] not in ("cpu", "cuda"):
        raise ValueError(f"device: expected 'cpu' or 'cuda', got {config.device!r}")


def check_augment_recipe(config) -> None:
    """ValueError unless ``augment_recipe`` names a recipe of :data:`pymeshpose.data.augment.AUGMENT_RECIPES`."""
    from pymeshpose.data.augment import AUGMENT_RECIPES

    if config.augment_recipe not in AUGMENT_RECIPES:
        raise ValueError(f"augment_recipe: expected one of {', '.join(AUGMENT_RECIPES)}, got {config.augment_recipe!r}")


def training_differences(config, other) -> list[str]:
    """Names of the fields, other than :data:`RUNTIME_FIELDS`, whose values differ between two configs."""
    return [
        f.name
        for f in fields(config)
        if f.name not in RUNTIME_FIELDS and getattr(config, f.name) != getattr(other, f.name)
    ]


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _has_type(v: Any, expected: type) -> bool:
    if expected is int:
        return _is_int(v)
    return isinstance(v, expected)


_TYPES: dict[str, type] = field_types(TrainConfig)
