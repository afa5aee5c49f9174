"""Regions of interest (ROIs): square boxes around objects, cropped and resized to the network input.

Pixel convention (OpenCV / BOP): integer coordinates are pixel centres, the pixel in row i, column j
covers [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]. A BOP box ``[x, y, w, h]`` (BOP's ``calc_2d_bbox``:
pixel columns x..x+w and rows y..y+h, w = x_max - x_min) covers
``[x - 0.5, x + w + 0.5] x [y - 0.5, y + h + 0.5]``: its centre is (x + w/2, y + h/2), its extent
(w + 1, h + 1).

An ROI is a square ``(x0, y0, x1, y1)`` in those continuous image coordinates (x1 - x0 = y1 - y0 =
its side L). Cropping it to S x S pixels maps [x0, x1] onto the S output pixels' extent
[-0.5, S - 0.5]:

    u_roi = s (u - x0) - 0.5,   v_roi = s (v - y0) - 0.5,   s = S / L,

i.e. ``(u_roi, v_roi, 1) = A (u, v, 1)`` with ``A = [[s, 0, -s x0 - 0.5], [0, s, -s y0 - 0.5], [0, 0, 1]]``,
and the ROI's own intrinsics are ``K_roi = A K`` (a point projects into the crop with K_roi).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from pymeshpose.data.augment import Augment
from pymeshpose.data.bop import BopDataset
from pymeshpose.data.objects import ObjectModel
from pymeshpose.data.targets import localizer_targets
from pymeshpose.geometry import ego_to_allo
from pymeshpose.geometry.boxes import ROI_PAD, bop_to_corners
from pymeshpose.geometry.boxes import square_roi as _square_roi
from pymeshpose.render import RenderObject, render_masks

__all__ = ["RoiDataset", "crop_roi", "jitter_roi", "roi_matrix", "square_roi"]

_DEFAULT_AUGMENT = Augment()


def square_roi(bbox, pad: float = ROI_PAD) -> np.ndarray:
    """Square ROI around a BOP box: same centre, side ``pad * max(w + 1, h + 1)`` (its padded extent).

    The ROI of :func:`pymeshpose.geometry.boxes.square_roi` of the box's corners
    (:func:`pymeshpose.geometry.boxes.bop_to_corners`), the same as inference takes about a detection.

    Args:
        bbox: ``[x, y, w, h]`` BOP box (module docstring), w, h >= 0.
        pad: padding factor, > 0 (1.5: the side is 1.5 times the box's longer extent).

    Returns:
        (4,) float64 ``(x0, y0, x1, y1)``, image pixels (module docstring).
    """
    return _square_roi(bop_to_corners(bbox), pad)


def jitter_roi(roi, rng: np.random.Generator, shift: float = 0.1, scale: float = 0.25) -> np.ndarray:
    """Randomly moves and resizes a square ROI (train-time jitter, as a detector's boxes vary).

    The centre moves by ``U[-shift, shift] * L`` in u and in v independently, the side is multiplied
    by ``2^U[-scale, scale]`` (log-uniform, so growing and shrinking are equally likely).

    Args:
        roi: (4,) ``(x0, y0, x1, y1)`` square ROI, image pixels.
        rng: the random generator.
        shift: largest centre shift as a fraction of the side, >= 0.
        scale: largest log2 change of the side, >= 0.

    Returns:
        (4,) float64 square ROI.
    """
    if not (shift >= 0 and scale >= 0):
        raise ValueError(f"shift, scale: expected values >= 0, got {shift}, {scale}")
    x0, y0, x1, y1 = (float(v) for v in roi)
    side = x1 - x0
    du, dv = rng.uniform(-shift, shift, 2) * side
    half = 0.5 * side * 2.0 ** rng.uniform(-scale, scale)
    cu, cv_ = 0.5 * (x0 + x1) + du, 0.5 * (y0 + y1) + dv
    return np.array([cu - half, cv_ - half, cu + half, cv_ + half])


def roi_matrix(roi, size: int) -> np.ndarray:
    """The (3, 3) float64 matrix A taking image pixels to ROI pixels (module docstring); K_roi = A @ K."""
    x0, y0, x1, y1 = (float(v) for v in roi)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"roi: expected x1 > x0 and y1 > y0, got {list(roi)}")
    if not (isinstance(size, (int, np.integer)) and size >= 1):
        raise ValueError(f"size: expected an integer >= 1, got {size!r}")
    sx, sy = size / (x1 - x0), size / (y1 - y0)
    return np.array([[sx, 0.0, -sx * x0 - 0.5], [0.0, sy, -sy * y0 - 0.5], [0.0, 0.0, 1.0]])


def crop_roi(image: np.ndarray, roi, size: int) -> np.ndarray:
    """Crops an ROI to ``size`` x ``size`` pixels by bilinear resampling (zeros outside the image).

    Output pixel (row r, column c) samples the image at ``A^-1 (c, r, 1)`` (module docstring). When
    the ROI is shrunk (L > size) the image is first low-passed with a Gaussian of sigma
    ``0.5 * sqrt((L / size)^2 - 1)`` (computed over the ROI's neighbourhood only), so the crop does
    not alias; the same crop is used for training and inference, so both see the same filtering.

    Args:
        image: (H, W) or (H, W, C) numpy array, uint8 or float32 (any channel order).
        roi: (4,) ``(x0, y0, x1, y1)`` square ROI, image pixels.
        size: output side in pixels.

    Returns:
        (size, size) or (size, size, C) array of the image's dtype.
    """
    if not isinstance(image, np.ndarray) or image.ndim not in (2, 3):
        raise ValueError(
            f"image: expected a (H, W) or (H, W, C) numpy array, got {getattr(image, 'shape', type(image).__name__)}"
        )
    if image.dtype not in (np.uint8, np.float32):
        raise TypeError(f"image: expected dtype uint8 or float32, got {image.dtype}")
    A = roi_matrix(roi, size)
    x0, y0, x1, y1 = (float(v) for v in roi)
    ratio = (x1 - x0) / size
    sigma = 0.5 * np.sqrt(ratio * ratio - 1.0) if ratio > 1.0 else 0.0
    h, w = image.shape[:2]
    # Work on the integer window that the ROI and the blur kernel touch (clipped to the image).
    m = int(np.ceil(3 * sigma)) + 2
    c0, r0 = max(0, int(np.floor(x0)) - m), max(0, int(np.floor(y0)) - m)
    c1, r1 = min(w, int(np.ceil(x1)) + m + 1), min(h, int(np.ceil(y1)) + m + 1)
    shape = (size, size) + image.shape[2:]
    if c1 <= c0 or r1 <= r0:
        return np.zeros(shape, image.dtype)
    window = image[r0:r1, c0:c1]
    if sigma > 0.0:
        k = 2 * int(np.ceil(3 * sigma)) + 1
        window = cv2.GaussianBlur(window, (k, k), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REPLICATE)
    A_window = A @ np.array([[1.0, 0.0, c0], [0.0, 1.0, r0], [0.0, 0.0, 1.0]])
    out = cv2.warpAffine(
        np.ascontiguousarray(window),
        A_window[:2],
        (size, size),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return out.reshape(shape)


class RoiDataset(torch.utils.data.Dataset):
    """ROI crops of one object's instances in a BOP split (real or synthetic), with every training target.

    One item per GT instance of ``obj_id`` with ``visib_fract >= min_visib`` (instances without
    scene_gt_info pass; instances with an empty box are left out), in the reader's order. Item i:

    1. ROI: :func:`square_roi` of the instance's ``bbox_visib`` (``box="visib"``) or ``bbox_obj``,
       padded by ``pad``; at train time jittered by :func:`jitter_roi` (``shift``, ``scale``), as the
       detector's boxes vary. The paper pads the detected box; at evaluation pass the detector's
       boxes through ``boxes``.
    2. Image: :func:`crop_roi` to ``size`` x ``size``, RGB in [0, 1]; at train time augmented online
       (``augment``, :class:`pymeshpose.data.augment.Augment`).
    3. Mask: the instance's visible mask (``mask="visib"``, what the image shows) or full silhouette
       (``"full"``), cropped the same way (bilinear, then >= 0.5), from the split's mask files
       (``mask_source="file"``) or rendered from the models in the GT poses of every instance of
       the image (``"render"``, for splits without masks such as the real LM-O test images; the
       visibility then ignores unannotated objects).
    4. Centroid: the paper's centroid is the centre of the object in model space; BOP models are
       centred near the model-frame origin, so its projection is that of t: ``uv = A (K t / t_z)``
       in ROI pixels (A: :func:`roi_matrix`). Masks and heatmaps at ``scales`` scales come from
       :func:`pymeshpose.data.targets.localizer_targets` (sigma ``sigma`` px at scale 0).
    5. Rotations: R_c the rotation onto the centroid's ray in the original image (K, t), the
       allocentric GT ``R_allo = R_c^T R`` (:func:`pymeshpose.geometry.ego_to_allo`), so
       ``R = R_c R_allo``.
    6. Mesh: level 0 of the object's mesh hierarchy in the allocentric frame,
       ``mesh = (R_allo @ V0^T)^T``, mm.

    Randomness (jitter, augmentation) comes from a generator seeded by (seed, epoch, index), so an
    item does not depend on the DataLoader's workers; :meth:`set_epoch` changes it per epoch (call it
    before iterating; DataLoader workers made with ``persistent_workers=True`` keep the old epoch).

    Args:
        bop_root, dataset, split: the BOP split (``BopDataset(bop_root, dataset, split)``).
        obj_id: the object.
        size: ROI side in pixels (the network input), divisible by 2^(scales - 1).
        pad: ROI padding factor (:func:`square_roi`), 1.5 by default.
        box: "visib" or "obj", the GT box the ROI is built on.
        train: apply jitter and augmentation.
        shift, scale: jitter ranges (:func:`jitter_roi`).
        augment: the online augmentation at train time (None: none).
        min_visib: smallest visib_fract kept.
        mask: "visib" or "full". mask_source: "file" or "render".
        scales, sigma: target scales and heatmap sigma (px at scale 0).
        images: None, or the (scene_id, im_id) pairs to keep (e.g. a LINEMOD training split).
        boxes: None, or {(scene_id, im_id, inst_id): [x, y, w, h]} boxes to use instead of the GT ones
            (e.g. detections), not jittered.
        model: the object's ``ObjectModel`` (None: loaded from the dataset's models folder).
        hierarchy: the object's ``MeshHierarchy`` (None: ``model.mesh_hierarchy()``, built or loaded
            from the cache with the defaults).
        seed: the random seed.

    Items are dicts of tensors (float32 unless said):
        image (3, S, S) RGB in [0, 1]; masks, heatmaps: lists of ``scales`` tensors
        (1, S / 2^i, S / 2^i); uv (2,) ROI pixels (scale 0, integer = pixel centre); roi (4,)
        (x0, y0, x1, y1) image pixels; K (3, 3) image intrinsics; K_roi (3, 3) = A K, the ROI's own
        intrinsics; R (3, 3), t (3,) mm egocentric GT (x_cam = R x_model + t); R_allo (3, 3);
        mesh (V, 3) mm; symmetries (S_sym, 3, 3) the rotations of the object's symmetry transforms
        (identity first); diameter () mm; visib_fract (); obj_id, scene_id, im_id, inst_id () int64.
    """

    def __init__(
        self,
        bop_root,
        dataset: str,
        split: str,
        obj_id: int,
        *,
        size: int = 128,
        pad: float = ROI_PAD,
        box: str = "visib",
        train: bool = True,
        shift: float = 0.1,
        scale: float = 0.25,
        augment: Augment | None = _DEFAULT_AUGMENT,
        min_visib: float = 0.1,
        mask: str = "visib",
        mask_source: str = "file",
        scales: int = 3,
        sigma: float = 5.0,
        images=None,
        boxes=None,
        model: ObjectModel | None = None,
        hierarchy=None,
        seed: int = 0,
    ):
        if box not in ("visib", "obj"):
            raise ValueError(f"box: expected 'visib' or 'obj', got {box!r}")
        if mask not in ("visib", "full"):
            raise ValueError(f"mask: expected 'visib' or 'full', got {mask!r}")
        if mask_source not in ("file", "render"):
            raise ValueError(f"mask_source: expected 'file' or 'render', got {mask_source!r}")
        if not isinstance(scales, int) or scales < 1:
            raise ValueError(f"scales: expected an integer >= 1, got {scales!r}")
        if not isinstance(size, int) or size < 1 or size % 2 ** (scales - 1):
            raise ValueError(f"size: expected a positive integer divisible by {2 ** (scales - 1)}, got {size!r}")
        if not (pad > 0):
            raise ValueError(f"pad: expected a factor > 0, got {pad}")
        self.bop = BopDataset(bop_root, dataset, split, obj_ids=[int(obj_id)])
        self.obj_id = int(obj_id)
        self.size, self.pad, self.box, self.train = size, float(pad), box, bool(train)
        self.shift, self.scale, self.augment = float(shift), float(scale), augment
        self.mask, self.mask_source, self.scales, self.sigma = mask, mask_source, scales, float(sigma)
        self.boxes = None if boxes is None else {tuple(int(x) for x in k): np.asarray(v) for k, v in boxes.items()}
        self.seed, self.epoch = int(seed), 0
        allowed = None if images is None else {(int(s), int(i)) for s, i in images}
        self._index = []
        for i in range(len(self.bop)):
            inst = self.bop[i]
            if allowed is not None and (inst.scene_id, inst.im_id) not in allowed:
                continue
            if inst.visib_fract is not None and inst.visib_fract < min_visib:
                continue
            gt_box = inst.bbox_visib if box == "visib" else inst.bbox_obj
            if self.boxes is None and gt_box is not None and gt_box[2] < 0:
                continue  # not visible at all: no box to crop around
            if mask_source == "file" and (inst.mask_visib_path if mask == "visib" else inst.mask_path) is None:
                raise FileNotFoundError(
                    f"{self.bop.split_dir}: scene {inst.scene_id}, image {inst.im_id}, instance {inst.inst_id}: no "
                    f"{'mask_visib' if mask == 'visib' else 'mask'} file; use mask_source='render' for splits "
                    "without masks"
                )
            if self.boxes is None and inst.bbox_visib is None:
                raise ValueError(f"{self.bop.split_dir}: no scene_gt_info.json (bbox_visib, bbox_obj); give boxes")
            self._index.append(i)
        self._objects: dict[int, ObjectModel] = {} if model is None else {self.obj_id: model}
        model = self._object(self.obj_id)
        if hierarchy is None:
            hierarchy = model.mesh_hierarchy()
        self.vertices = hierarchy.vertices[0].detach().cpu().to(torch.float64)
        self.symmetries = torch.as_tensor(np.ascontiguousarray(model.symmetries[:, :3, :3]), dtype=torch.float32)
        self.diameter = float(model.diameter)

    def _object(self, obj_id: int) -> ObjectModel:
        if obj_id not in self._objects:
            self._objects[obj_id] = ObjectModel.from_bop(Path(self.bop.models_dir), obj_id)
        return self._objects[obj_id]

    def set_epoch(self, epoch: int) -> None:
        """Changes the random jitter and augmentation of every item (call once per training epoch)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self._index)

    def _instance_mask(self, inst) -> np.ndarray:
        if self.mask_source == "file":
            return inst.mask_visib if self.mask == "visib" else inst.mask
        img = self.bop.image(inst.scene_id, inst.im_id)
        objs = []
        for other in img.instances:
            m = self._object(other.obj_id)
            objs.append(RenderObject(m.vertices, m.faces, other.R, other.t))
        h, w = inst.image.shape[:2]
        masks = render_masks(objs, img.K, h, w)
        return (masks.visible if self.mask == "visib" else masks.full)[inst.inst_id]

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index: expected in [{-len(self)}, {len(self)}), got {i}")
        i = i % len(self)
        inst = self.bop[self._index[i]]
        rng = np.random.default_rng(np.random.SeedSequence(entropy=self.seed, spawn_key=(self.epoch, i)))
        key = (inst.scene_id, inst.im_id, inst.inst_id)
        if self.boxes is not None:
            if key not in self.boxes:
                raise KeyError(f"boxes: no box for scene {key[0]}, image {key[1]}, instance {key[2]}")
            roi = square_roi(self.boxes[key], self.pad)
        else:
            roi = square_roi(inst.bbox_visib if self.box == "visib" else inst.bbox_obj, self.pad)
            if self.train:
                roi = jitter_roi(roi, rng, self.shift, self.scale)
        S = self.size
        A = roi_matrix(roi, S)
        image = crop_roi(inst.image, roi, S).astype(np.float32) / np.float32(255.0)
        if self.train and self.augment is not None:
            image = self.augment(image, rng)
        full_mask = self._instance_mask(inst)
        if full_mask.shape != inst.image.shape[:2]:
            # cropped at the same ROI, a mask of another size would silently be a wrong target
            path = inst.mask_visib_path if self.mask == "visib" else inst.mask_path
            (h, w), (hi, wi) = full_mask.shape, inst.image.shape[:2]
            raise ValueError(f"{path}: mask of {w} x {h} pixels, its image {inst.rgb_path} is {wi} x {hi}")
        mask = crop_roi(full_mask.astype(np.float32), roi, S) >= 0.5
        K, R, t = inst.K, inst.R, inst.t
        p = A @ (K @ t)
        uv = p[:2] / p[2]
        targets = localizer_targets(
            torch.from_numpy(mask[None]).float(),
            torch.from_numpy(uv).float(),
            scales=self.scales,
            sigma=self.sigma,
        )
        R64, t64 = torch.from_numpy(R), torch.from_numpy(t)
        R_allo = ego_to_allo(R64, t64)
        mesh = self.vertices @ R_allo.mT
        f32 = torch.float32
        return {
            "image": torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))),
            "masks": targets["masks"],
            "heatmaps": targets["heatmaps"],
            "uv": torch.from_numpy(uv).to(f32),
            "roi": torch.from_numpy(np.asarray(roi)).to(f32),
            "K": torch.from_numpy(K).to(f32),
            "K_roi": torch.from_numpy(A @ K).to(f32),
            "R": R64.to(f32),
            "t": t64.to(f32),
            "R_allo": R_allo.to(f32),
            "mesh": mesh.to(f32),
            "symmetries": self.symmetries,
            "diameter": torch.tensor(self.diameter, dtype=f32),
            "visib_fract": torch.tensor(np.nan if inst.visib_fract is None else inst.visib_fract, dtype=f32),
            "obj_id": torch.tensor(self.obj_id),
            "scene_id": torch.tensor(inst.scene_id),
            "im_id": torch.tensor(inst.im_id),
            "inst_id": torch.tensor(inst.inst_id),
        }
