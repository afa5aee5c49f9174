"""Reading a BOP split: images and their ground-truth instances (:class:`BopDataset`), and BOP's
scene_gt_info statistics from masks."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Iterator

import numpy as np

from pymeshpose.data.bop._validate import (
    _RGB_EXTS,
    _err,
    orthonormalize,
)
from pymeshpose.data.bop.files import (
    load_camera,
    load_models_info,
    load_scene_camera,
    load_scene_gt,
    load_scene_gt_info,
    load_targets,
)
from pymeshpose.data.bop.images import (
    load_depth,
    load_image,
    load_mask,
)
from pymeshpose.geometry.boxes import mask_to_bop

# ----------------------------------------------------------------------------------------------
# GT info from masks
# ----------------------------------------------------------------------------------------------


def gt_info_from_masks(mask: np.ndarray, mask_visib: np.ndarray, depth_valid: np.ndarray | None = None) -> dict:
    """Computes a ``scene_gt_info`` entry of one instance from its masks.

    Args:
        mask: (H, W) bool, the full silhouette of the object (occluded parts included).
        mask_visib: (H, W) bool, its visible part.
        depth_valid: (H, W) bool, pixels with a depth measurement; None = all valid.

    Returns:
        dict as :func:`load_scene_gt_info` entries. Unlike BOP's ``calc_gt_info`` (which renders on a 3x
        larger canvas), bbox_obj and px_count_all only count pixels inside the image.
    """
    mask, mask_visib = np.asarray(mask, dtype=bool), np.asarray(mask_visib, dtype=bool)
    if mask.ndim != 2 or mask.shape != mask_visib.shape:
        raise ValueError(
            f"mask, mask_visib: expected two (H, W) arrays of one shape, got {mask.shape}, {mask_visib.shape}"
        )
    valid = np.ones_like(mask) if depth_valid is None else np.asarray(depth_valid, dtype=bool)
    if valid.shape != mask.shape:
        raise ValueError(f"depth_valid: expected shape {mask.shape}, got {valid.shape}")
    px_all, px_visib = int(mask.sum()), int(mask_visib.sum())
    return {
        "bbox_obj": mask_to_bop(mask) if px_visib else np.full(4, -1, np.int64),
        "bbox_visib": mask_to_bop(mask_visib),
        "px_count_all": px_all,
        "px_count_valid": int((mask & valid).sum()),
        "px_count_visib": px_visib,
        "visib_fract": px_visib / px_all if px_all else 0.0,
    }


# ----------------------------------------------------------------------------------------------
# Dataset reader
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BopInstance:
    """One ground-truth object instance in one image. Images and masks load on first access.

    Attributes:
        scene_id, im_id: the image; inst_id: the instance's index in the image's scene_gt list.
        obj_id: the object.
        K: (3, 3) float64 intrinsics of the image.
        R: (3, 3) float64, model-to-camera rotation, re-orthonormalised (:func:`orthonormalize`).
        t: (3,) float64, mm, camera frame; x_cam = R @ x_model + t.
        bbox_obj, bbox_visib: (4,) int64 [x, y, w, h] pixels, or None without scene_gt_info.json.
        visib_fract: visible fraction of the silhouette in [0, 1], or None.
        px_count_all, px_count_valid, px_count_visib: pixel counts, or None.
        depth_scale: millimetres per depth unit.
        rgb_path, depth_path, mask_path, mask_visib_path: files (None where the dataset has none).
    """

    scene_id: int
    im_id: int
    inst_id: int
    obj_id: int
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    bbox_obj: np.ndarray | None
    bbox_visib: np.ndarray | None
    visib_fract: float | None
    px_count_all: int | None
    px_count_valid: int | None
    px_count_visib: int | None
    depth_scale: float
    rgb_path: Path | None
    depth_path: Path | None
    mask_path: Path | None
    mask_visib_path: Path | None

    @cached_property
    def image(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        return _load_rgb(self.rgb_path, self.scene_id, self.im_id)

    @cached_property
    def depth(self) -> np.ndarray | None:
        """(H, W) float32 depth in mm (0 = no measurement), None without a depth image."""
        return None if self.depth_path is None else load_depth(self.depth_path) * np.float32(self.depth_scale)

    @cached_property
    def mask(self) -> np.ndarray | None:
        """(H, W) bool full silhouette (occluded parts included), None without a mask file."""
        return None if self.mask_path is None else load_mask(self.mask_path)

    @cached_property
    def mask_visib(self) -> np.ndarray | None:
        """(H, W) bool visible silhouette, None without a mask file."""
        return None if self.mask_visib_path is None else load_mask(self.mask_visib_path)


@dataclass(frozen=True, eq=False)
class BopImage:
    """One image with all its ground-truth instances. The image loads on first access.

    Attributes:
        scene_id, im_id: the image.
        K: (3, 3) float64 intrinsics. depth_scale: mm per depth unit.
        instances: every GT instance of the image, in scene_gt order (index = inst_id).
        target_inst_ids: the inst_ids the dataset selects (targets / obj_ids filters).
    """

    scene_id: int
    im_id: int
    K: np.ndarray
    depth_scale: float
    rgb_path: Path | None
    depth_path: Path | None
    instances: tuple[BopInstance, ...]
    target_inst_ids: tuple[int, ...] = field(default=())

    @cached_property
    def image(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        return _load_rgb(self.rgb_path, self.scene_id, self.im_id)

    @cached_property
    def depth(self) -> np.ndarray | None:
        """(H, W) float32 depth in mm (0 = no measurement), None without a depth image."""
        return None if self.depth_path is None else load_depth(self.depth_path) * np.float32(self.depth_scale)


def _load_rgb(path: Path | None, scene_id: int, im_id: int) -> np.ndarray:
    if path is None:
        raise FileNotFoundError(
            f"scene {scene_id}, image {im_id}: no image file rgb/{im_id:06d}.(png|jpg) "
            f"or gray/{im_id:06d}.(png|tif) in the scene folder"
        )
    return load_image(path)


@dataclass
class _Scene:
    scene_id: int
    dir: Path
    image_files: dict[int, Path]
    depth_files: dict[int, Path]
    mask_files: set[str]
    mask_visib_files: set[str]


def _list_images(folder: Path) -> dict[int, Path]:
    out = {}
    if folder.is_dir():
        for entry in os.scandir(folder):
            stem, ext = os.path.splitext(entry.name)
            if ext.lower() in _RGB_EXTS and stem.isdigit():
                out.setdefault(int(stem), Path(entry.path))
    return out


def _list_names(folder: Path) -> set[str]:
    return {e.name for e in os.scandir(folder)} if folder.is_dir() else set()


class BopDataset:
    """A BOP dataset split, indexed per GT instance; files are read lazily.

    ``len(ds)`` and ``ds[i]`` (a :class:`BopInstance`) run over the selected instances, ordered by
    (scene_id, im_id, inst_id); ``ds.image(scene_id, im_id)`` gives an image with all its instances and
    ``ds.image_keys`` the images holding selected instances. At construction only the scene JSON files are
    parsed (and validated); images, depth and masks are read when accessed.

    Selection: with ``targets`` (a targets file), per target (scene_id, im_id, obj_id, inst_count) the
    ``inst_count`` instances of obj_id in that image with the largest visib_fract are selected (the first
    ones in scene_gt order without scene_gt_info); a target naming an image or more instances than the
    split has raises ValueError. ``obj_ids`` keeps only those objects.

    Args:
        root: folder holding the datasets.
        dataset: dataset name (folder under root), e.g. "lmo".
        split: split folder, e.g. "test", "train_pbr", "test_primesense".
        targets: None (all GT instances), "bop19" (``<root>/<dataset>/test_targets_bop19.json``) or a path.
        obj_ids: objects to keep, None for all.
        models: name of the models folder ("models", "models_eval", "models_cad", ...).
    """

    def __init__(self, root, dataset: str, split: str = "test", targets=None, obj_ids=None, models: str = "models"):
        self.dataset_dir = Path(root) / dataset
        self.split_dir = self.dataset_dir / split
        self.models_dir = self.dataset_dir / models
        self.split = split
        if not self.split_dir.is_dir():
            raise FileNotFoundError(f"{self.split_dir}: split folder not found")
        camera_path = self.dataset_dir / "camera.json"
        self.camera = load_camera(camera_path) if camera_path.is_file() else None
        info_path = self.models_dir / "models_info.json"
        self.models_info = load_models_info(info_path) if info_path.is_file() else None

        self._scenes: dict[int, _Scene] = {}
        # per image: (scene_id, im_id) -> (K, depth_scale, first global instance index, instance count)
        self._images: dict[tuple[int, int], tuple[np.ndarray, float, int, int]] = {}
        cols: dict[str, list] = {
            k: [] for k in ("scene", "im", "inst", "obj", "R", "t", "bbox_obj", "bbox_visib", "px", "visib", "has_info")
        }
        for scene_dir in sorted(p for p in self.split_dir.iterdir() if p.is_dir() and p.name.isdigit()):
            self._add_scene(int(scene_dir.name), scene_dir, cols)
        n = len(cols["scene"])
        self._scene = np.array(cols["scene"], dtype=np.int64)
        self._im = np.array(cols["im"], dtype=np.int64)
        self._inst = np.array(cols["inst"], dtype=np.int64)
        self._obj = np.array(cols["obj"], dtype=np.int64)
        self._R = orthonormalize(np.array(cols["R"], dtype=np.float64).reshape(n, 3, 3))
        self._t = np.array(cols["t"], dtype=np.float64).reshape(n, 3)
        self._bbox_obj = np.array(cols["bbox_obj"], dtype=np.int64).reshape(n, 4)
        self._bbox_visib = np.array(cols["bbox_visib"], dtype=np.int64).reshape(n, 4)
        self._px = np.array(cols["px"], dtype=np.int64).reshape(n, 3)
        self._visib = np.array(cols["visib"], dtype=np.float64)
        self._has_info = np.array(cols["has_info"], dtype=bool)

        self.targets: list[dict] | None = None
        selected = np.ones(n, dtype=bool)
        if targets is not None:
            path = self.dataset_dir / "test_targets_bop19.json" if targets == "bop19" else Path(targets)
            self.targets = load_targets(path)
            selected = self._select_targets(path, self.targets)
        if obj_ids is not None:
            selected &= np.isin(self._obj, np.asarray(list(obj_ids), dtype=np.int64))
        self._index = np.flatnonzero(selected)
        self._selected = selected
        keys = sorted({(int(s), int(i)) for s, i in zip(self._scene[self._index], self._im[self._index])})
        self.image_keys: tuple[tuple[int, int], ...] = tuple(keys)

    # -- construction helpers -----------------------------------------------------------------

    def _add_scene(self, scene_id: int, scene_dir: Path, cols: dict) -> None:
        gt_path, cam_path, info_path = (
            scene_dir / n for n in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json")
        )
        scene_gt = load_scene_gt(gt_path)
        scene_cam = load_scene_camera(cam_path)
        scene_info = load_scene_gt_info(info_path) if info_path.is_file() else None
        rgb = _list_images(scene_dir / "rgb") or _list_images(scene_dir / "gray")
        self._scenes[scene_id] = _Scene(
            scene_id,
            scene_dir,
            rgb,
            _list_images(scene_dir / "depth"),
            _list_names(scene_dir / "mask"),
            _list_names(scene_dir / "mask_visib"),
        )
        default_scale = self.camera["depth_scale"] if self.camera else 1.0
        for im_id, gts in scene_gt.items():
            if im_id not in scene_cam:
                raise _err(cam_path, f"image {im_id}", "missing (the image is in scene_gt.json)")
            cam = scene_cam[im_id]
            infos = None
            if scene_info is not None:
                infos = scene_info.get(im_id)
                if infos is None or len(infos) != len(gts):
                    got = "none" if infos is None else len(infos)
                    raise _err(
                        info_path, f"image {im_id}", f"expected {len(gts)} instances (as scene_gt.json), got {got}"
                    )
            self._images[(scene_id, im_id)] = (
                cam["cam_K"],
                cam.get("depth_scale", default_scale),
                len(cols["scene"]),
                len(gts),
            )
            for k, gt in enumerate(gts):
                cols["scene"].append(scene_id)
                cols["im"].append(im_id)
                cols["inst"].append(k)
                cols["obj"].append(gt["obj_id"])
                cols["R"].append(gt["cam_R_m2c"])
                cols["t"].append(gt["cam_t_m2c"])
                info = infos[k] if infos is not None else None
                cols["has_info"].append(info is not None)
                cols["bbox_obj"].append(info["bbox_obj"] if info else [-1] * 4)
                cols["bbox_visib"].append(info["bbox_visib"] if info else [-1] * 4)
                cols["px"].append(
                    [info[n] for n in ("px_count_all", "px_count_valid", "px_count_visib")] if info else [-1] * 3
                )
                cols["visib"].append(info["visib_fract"] if info else np.nan)

    def _select_targets(self, path: Path, targets: list[dict]) -> np.ndarray:
        selected = np.zeros(len(self._scene), dtype=bool)
        for k, t in enumerate(targets):
            key = (t["scene_id"], t["im_id"])
            if key not in self._images:
                raise _err(path, f"target {k}", f"scene {key[0]}, image {key[1]} is not in {self.split_dir}")
            _, _, start, count = self._images[key]
            cand = start + np.flatnonzero(self._obj[start : start + count] == t["obj_id"])
            if len(cand) < t["inst_count"]:
                raise _err(
                    path,
                    f"target {k}",
                    f"'inst_count' {t['inst_count']} exceeds the {len(cand)} instances of "
                    f"object {t['obj_id']} in scene {key[0]}, image {key[1]}",
                )
            if self._has_info[cand].all():
                cand = cand[np.argsort(-self._visib[cand], kind="stable")]
            selected[cand[: t["inst_count"]]] = True
        return selected

    # -- access -------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._index)

    def __getitem__(self, i: int) -> BopInstance:
        if not isinstance(i, (int, np.integer)) or isinstance(i, bool):
            raise TypeError(f"index: expected an integer, got {type(i).__name__}")
        n = len(self._index)
        if not -n <= i < n:
            raise IndexError(f"index: expected in [{-n}, {n}), got {i}")
        return self._instance(int(self._index[i]))

    def __iter__(self) -> Iterator[BopInstance]:
        for j in self._index:
            yield self._instance(int(j))

    def _instance(self, j: int) -> BopInstance:
        scene_id, im_id, inst_id = int(self._scene[j]), int(self._im[j]), int(self._inst[j])
        scene = self._scenes[scene_id]
        K, depth_scale, _, _ = self._images[(scene_id, im_id)]
        name = f"{im_id:06d}_{inst_id:06d}.png"
        info = bool(self._has_info[j])
        px = self._px[j]
        return BopInstance(
            scene_id=scene_id,
            im_id=im_id,
            inst_id=inst_id,
            obj_id=int(self._obj[j]),
            K=K.copy(),
            R=self._R[j].copy(),
            t=self._t[j].copy(),
            bbox_obj=self._bbox_obj[j].copy() if info else None,
            bbox_visib=self._bbox_visib[j].copy() if info else None,
            visib_fract=float(self._visib[j]) if info else None,
            px_count_all=int(px[0]) if info else None,
            px_count_valid=int(px[1]) if info else None,
            px_count_visib=int(px[2]) if info else None,
            depth_scale=float(depth_scale),
            rgb_path=scene.image_files.get(im_id),
            depth_path=scene.depth_files.get(im_id),
            mask_path=scene.dir / "mask" / name if name in scene.mask_files else None,
            mask_visib_path=scene.dir / "mask_visib" / name if name in scene.mask_visib_files else None,
        )

    @property
    def scene_ids(self) -> tuple[int, ...]:
        """Every scene of the split, sorted."""
        return tuple(self._scenes)

    def image(self, scene_id: int, im_id: int) -> BopImage:
        """The image (scene_id, im_id) with all its GT instances (selected or not)."""
        key = (int(scene_id), int(im_id))
        if key not in self._images:
            raise KeyError(f"scene {scene_id}, image {im_id}: not in {self.split_dir}")
        K, depth_scale, start, count = self._images[key]
        scene = self._scenes[key[0]]
        instances = tuple(self._instance(j) for j in range(start, start + count))
        chosen = tuple(int(self._inst[j]) for j in range(start, start + count) if self._selected[j])
        return BopImage(
            scene_id=key[0],
            im_id=key[1],
            K=K.copy(),
            depth_scale=float(depth_scale),
            rgb_path=scene.image_files.get(key[1]),
            depth_path=scene.depth_files.get(key[1]),
            instances=instances,
            target_inst_ids=chosen,
        )

    def images(self) -> Iterator[BopImage]:
        """The images holding selected instances, in ``image_keys`` order."""
        for scene_id, im_id in self.image_keys:
            yield self.image(scene_id, im_id)

    def __repr__(self) -> str:
        return (
            f"BopDataset({str(self.split_dir)!r}, {len(self)} instances in {len(self.image_keys)} images, "
            f"{len(self._scenes)} scenes)"
        )
