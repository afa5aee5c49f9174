"""Writing a BOP split image by image (:class:`BopWriter`)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from pymeshpose.data.bop.files import (
    load_scene_camera,
    load_scene_gt,
    load_scene_gt_info,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
)
from pymeshpose.data.bop.images import (
    save_depth,
    save_image,
    save_mask,
)

# ----------------------------------------------------------------------------------------------
# Dataset writer
# ----------------------------------------------------------------------------------------------


class BopWriter:
    """Writes images and annotations into the BOP layout (``<root>/<dataset>/<split>/<scene>/...``).

    Images and masks are written (atomically) by :meth:`add_image`; the scene JSON files are rewritten
    (atomically) by :meth:`flush`, which ``close`` and leaving a ``with`` block call. Adding to a scene
    whose JSON files already exist extends them (resuming an interrupted run); re-adding an image replaces
    its entries.

    Example::

        with BopWriter(root, "mydata", "train_pbr") as w:
            w.add_image(0, 0, rgb, K, [{"obj_id": 1, "cam_R_m2c": R, "cam_t_m2c": t}], masks=[m], masks_visib=[mv])

    Args:
        root, dataset, split: destination folders.
        image_ext: ".jpg" (BOP PBR renders) or ".png".
        jpg_quality: JPEG quality in [0, 100].
    """

    def __init__(self, root, dataset: str, split: str, image_ext: str = ".jpg", jpg_quality: int = 95):
        if image_ext.lower() not in (".jpg", ".jpeg", ".png"):
            raise ValueError(f"image_ext: expected '.jpg' or '.png', got {image_ext!r}")
        self.dataset_dir = Path(root) / dataset
        self.split_dir = self.dataset_dir / split
        self.image_ext = image_ext.lower()
        self.jpg_quality = int(jpg_quality)
        self._scenes: dict[int, dict[str, dict]] = {}
        self._dirty: set[int] = set()

    def scene_dir(self, scene_id: int) -> Path:
        return self.split_dir / f"{int(scene_id):06d}"

    def _scene(self, scene_id: int) -> dict[str, dict]:
        if scene_id not in self._scenes:
            d = self.scene_dir(scene_id)
            s = {"gt": {}, "camera": {}, "info": {}}
            if (d / "scene_gt.json").is_file():
                s["gt"] = load_scene_gt(d / "scene_gt.json")
                s["camera"] = load_scene_camera(d / "scene_camera.json")
                if (d / "scene_gt_info.json").is_file():
                    s["info"] = load_scene_gt_info(d / "scene_gt_info.json")
            self._scenes[scene_id] = s
        return self._scenes[scene_id]

    def add_image(
        self,
        scene_id: int,
        im_id: int,
        image: np.ndarray | None,
        K: np.ndarray,
        gts: Sequence[dict],
        gt_info: Sequence[dict] | None = None,
        masks: Sequence[np.ndarray] | None = None,
        masks_visib: Sequence[np.ndarray] | None = None,
        depth: np.ndarray | None = None,
        depth_scale: float = 1.0,
    ) -> None:
        """Adds one image with its ground truth.

        Args:
            scene_id, im_id: non-negative ids (file names are 6-digit zero-padded).
            image: (H, W, 3) uint8 RGB, or None to write annotations only.
            K: (3, 3) intrinsics.
            gts: per instance {"obj_id": int, "cam_R_m2c": (3, 3), "cam_t_m2c": (3,) mm}.
            gt_info: per instance scene_gt_info entries (e.g. :func:`gt_info_from_masks`), or None.
            masks, masks_visib: per instance (H, W) bool, or None.
            depth: (H, W) depth in mm, saved as round(depth / depth_scale) in a 16-bit PNG, or None.
            depth_scale: mm per stored depth unit.
        """
        scene_id, im_id = int(scene_id), int(im_id)
        if scene_id < 0 or im_id < 0:
            raise ValueError(f"scene_id, im_id: expected non-negative ids, got {scene_id}, {im_id}")
        n = len(gts)
        for name, seq in (("gt_info", gt_info), ("masks", masks), ("masks_visib", masks_visib)):
            if seq is not None and len(seq) != n:
                raise ValueError(f"{name}: expected {n} entries (one per gt), got {len(seq)}")
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise ValueError(f"K: expected a finite (3, 3) matrix, got shape {K.shape}")
        entries = []
        for k, gt in enumerate(gts):
            R = np.asarray(gt["cam_R_m2c"], dtype=np.float64)
            t = np.asarray(gt["cam_t_m2c"], dtype=np.float64).reshape(-1)
            if R.shape != (3, 3) or t.shape != (3,):
                raise ValueError(f"gts[{k}]: expected cam_R_m2c (3, 3) and cam_t_m2c (3,), got {R.shape}, {t.shape}")
            entries.append({"obj_id": int(gt["obj_id"]), "cam_R_m2c": R, "cam_t_m2c": t})
        d = self.scene_dir(scene_id)
        if image is not None:
            save_image(d / "rgb" / f"{im_id:06d}{self.image_ext}", image, self.jpg_quality)
        if depth is not None:
            save_depth(d / "depth" / f"{im_id:06d}.png", np.asarray(depth, dtype=np.float64) / depth_scale)
        for folder, seq in (("mask", masks), ("mask_visib", masks_visib)):
            for k, m in enumerate(seq or ()):
                save_mask(d / folder / f"{im_id:06d}_{k:06d}.png", np.asarray(m))
        s = self._scene(scene_id)
        s["gt"][im_id] = entries
        cam = {"cam_K": K}
        if depth is not None or depth_scale != 1.0:
            cam["depth_scale"] = float(depth_scale)
        s["camera"][im_id] = cam
        if gt_info is not None:
            s["info"][im_id] = list(gt_info)
        else:
            s["info"].pop(im_id, None)
        self._dirty.add(scene_id)

    def flush(self) -> None:
        """Writes the JSON files of every scene changed since the last flush."""
        for scene_id in sorted(self._dirty):
            s, d = self._scenes[scene_id], self.scene_dir(scene_id)
            save_scene_gt(d / "scene_gt.json", s["gt"])
            save_scene_camera(d / "scene_camera.json", s["camera"])
            if s["info"]:
                missing = sorted(set(s["gt"]) - set(s["info"]))
                if missing:
                    raise ValueError(
                        f"{d / 'scene_gt_info.json'}: images {missing[:5]} have no gt_info while others "
                        "do; give gt_info for every image of a scene or for none"
                    )
                save_scene_gt_info(d / "scene_gt_info.json", s["info"])
        self._dirty.clear()

    def close(self) -> None:
        self.flush()

    def __enter__(self) -> "BopWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.flush()
