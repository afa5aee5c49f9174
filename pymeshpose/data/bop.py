"""Reading and writing datasets in the BOP format (https://bop.felk.cvut.cz).

Layout (``<root>/<dataset>/``)::

    camera.json                       default intrinsics (fx, fy, cx, cy, width, height, depth_scale)
    models*/models_info.json          per object: diameter, bbox, symmetries (see objects.py)
    models*/obj_{obj_id:06d}.ply      meshes, millimetres
    test_targets_bop19.json           [{scene_id, im_id, obj_id, inst_count}, ...]
    <split>/{scene_id:06d}/
        scene_gt.json                 {im_id: [{obj_id, cam_R_m2c (9, row-major), cam_t_m2c (3, mm)}, ...]}
        scene_camera.json             {im_id: {cam_K (9, row-major), depth_scale, ...}}
        scene_gt_info.json            {im_id: [{bbox_obj, bbox_visib, px_count_*, visib_fract}, ...]} (optional)
        rgb/{im_id:06d}.png|.jpg      colour images (or gray/ for grey-level datasets)
        depth/{im_id:06d}.png         uint16 depth, depth_mm = value * depth_scale (optional)
        mask/{im_id:06d}_{inst_id:06d}.png        full silhouette of GT instance inst_id (optional)
        mask_visib/{im_id:06d}_{inst_id:06d}.png  its visible part (optional)

Conventions: a pose maps model to camera, x_cam = R @ x_model + t, t in millimetres; K is the pinhole
matrix, u = fx * x / z + cx, v = fy * y / z + cy, with integer (u, v) at pixel centres (the pixel in row
i, column j is centred at (u, v) = (j, i)). A 2D box is [x, y, w, h] in pixels: (x, y) the column and row
of its top-left pixel, w = x_max - x_min and h = y_max - y_min over its pixels (BOP's ``calc_2d_bbox``),
[-1, -1, -1, -1] for an invisible object.

Every ``load_*`` has a paired ``save_*`` taking what the load returns, so that
``load_x(p)`` after ``save_x(p, content)`` gives back ``content``. Every save is atomic: the file is written
beside its destination under a temporary name and moved into place with ``os.replace``, so an interrupted
writer leaves either the old file or the new one, never a half-written one (durability against power loss,
which would need an fsync per file, is not attempted).

Errors: a missing required file raises FileNotFoundError naming it; a malformed one raises ValueError
naming the file and the element, e.g.
``ValueError(".../scene_gt.json: image 3, instance 0: 'cam_R_m2c' expected 9 numbers, got 8")``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Iterator, Sequence

import cv2
import numpy as np

from pymeshpose._io import atomic_write_bytes
from pymeshpose.geometry.boxes import mask_to_bop

__all__ = [
    "load_json",
    "save_json",
    "load_camera",
    "save_camera",
    "load_scene_gt",
    "save_scene_gt",
    "load_scene_camera",
    "save_scene_camera",
    "load_scene_gt_info",
    "save_scene_gt_info",
    "load_models_info",
    "save_models_info",
    "load_targets",
    "save_targets",
    "load_image",
    "save_image",
    "load_mask",
    "save_mask",
    "load_depth",
    "save_depth",
    "load_bop_results",
    "save_bop_results",
    "gt_info_from_masks",
    "orthonormalize",
    "BopInstance",
    "BopImage",
    "BopDataset",
    "BopWriter",
]

_RGB_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
_GT_INFO_FIELDS = ("bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib", "visib_fract")
_MODELS_INFO_NUMBERS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


# ----------------------------------------------------------------------------------------------
# Atomic writes
# ----------------------------------------------------------------------------------------------


# ----------------------------------------------------------------------------------------------
# Validation helpers (messages: "<file>: <where>: '<field>' expected ..., got ...")
# ----------------------------------------------------------------------------------------------


def _err(path, where: str, message: str) -> ValueError:
    return ValueError(f"{path}: {where + ': ' if where else ''}{message}")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _numbers(value, n: int, path, where: str, name: str, integer: bool = False) -> np.ndarray:
    """Validates a JSON list of ``n`` finite numbers (integers if ``integer``); returns float64/int64."""
    kind = "integers" if integer else "numbers"
    if not isinstance(value, (list, tuple)):
        raise _err(path, where, f"'{name}' expected a list of {n} {kind}, got {type(value).__name__}")
    if len(value) != n:
        raise _err(path, where, f"'{name}' expected {n} {kind}, got {len(value)}")
    for k, x in enumerate(value):
        ok = (isinstance(x, int) or (isinstance(x, float) and x.is_integer())) if integer else _is_number(x)
        if not ok or isinstance(x, bool) or not math.isfinite(x):
            raise _err(path, where, f"'{name}' expected {kind}, got {x!r} at position {k}")
    return np.array(value, dtype=np.int64 if integer else np.float64)


def _number(value, path, where: str, name: str, integer: bool = False) -> float | int:
    if integer:
        if not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())) or isinstance(value, bool):
            raise _err(path, where, f"'{name}' expected an integer, got {value!r}")
        return int(value)
    if not _is_number(value) or not math.isfinite(value):
        raise _err(path, where, f"'{name}' expected a finite number, got {value!r}")
    return float(value)


def _field(entry: dict, name: str, path, where: str):
    if not isinstance(entry, dict):
        raise _err(path, where, f"expected an object, got {type(entry).__name__}")
    if name not in entry:
        raise _err(path, where, f"missing field '{name}'")
    return entry[name]


def _int_keyed(content, path, what: str) -> dict[int, Any]:
    """Checks that a JSON object has integer keys ("3", "000003"); returns it keyed by int, sorted."""
    if not isinstance(content, dict):
        raise _err(path, "", f"expected a JSON object keyed by {what} id, got {type(content).__name__}")
    out = {}
    for key, value in content.items():
        try:
            k = int(key)
        except ValueError:
            raise _err(path, "", f"expected integer {what} ids as keys, got {key!r}") from None
        out[k] = value
    return dict(sorted(out.items()))


def _tolist(x, name: str, shape: tuple[int, ...], path=None) -> list:
    a = np.asarray(x, dtype=np.float64)
    if a.size != math.prod(shape):
        raise ValueError(
            f"{path}: " * (path is not None) + f"{name}: expected {math.prod(shape)} numbers "
            f"(shape {shape}), got shape {a.shape}"
        )
    if not np.isfinite(a).all():
        raise ValueError(f"{path}: " * (path is not None) + f"{name}: expected finite values, got NaN or inf")
    return a.reshape(-1).tolist()


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Projects a matrix onto the nearest rotation (Frobenius norm) by SVD.

    R = U diag(1, 1, det(U V^T)) V^T for M = U S V^T. BOP ground truth is stored with 8 decimals and has
    |det(R) - 1| up to ~0.014, so losses and metrics that assume R^T R = I get this projection.

    Args:
        R: (..., 3, 3) float.

    Returns:
        (..., 3, 3) float64, orthonormal with det = +1.
    """
    M = np.asarray(R, dtype=np.float64)
    if M.shape[-2:] != (3, 3):
        raise ValueError(f"R: expected shape (..., 3, 3), got {M.shape}")
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt


# ----------------------------------------------------------------------------------------------
# JSON
# ----------------------------------------------------------------------------------------------


def load_json(path) -> Any:
    """Loads a JSON file; FileNotFoundError naming it when missing, ValueError when not valid JSON."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: file not found") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: invalid JSON ({e})") from None


def save_json(path, content) -> None:
    """Saves JSON the way the BOP toolkit does (one top-level entry per line, keys sorted), atomically.

    Integer keys of a top-level dict are sorted numerically and written as strings.
    """

    def dumps(v):
        return json.dumps(v, sort_keys=True, allow_nan=False)

    if isinstance(content, dict):
        items = sorted(
            content.items(),
            key=lambda kv: (not isinstance(kv[0], int), kv[0] if isinstance(kv[0], int) else str(kv[0])),
        )
        body = ",\n".join(f"  {json.dumps(str(k))}: {dumps(v)}" for k, v in items)
        text = "{\n" + body + ("\n" if items else "") + "}"
    elif isinstance(content, list):
        body = ",\n".join(f"  {dumps(v)}" for v in content)
        text = "[\n" + body + ("\n" if content else "") + "]"
    else:
        text = dumps(content)
    atomic_write_bytes(path, (text + "\n").encode("utf-8"))


# ----------------------------------------------------------------------------------------------
# camera.json
# ----------------------------------------------------------------------------------------------


def load_camera(path) -> dict:
    """Loads a dataset's ``camera.json``.

    Returns:
        dict with K (3, 3) float64 pixels, width and height (int, pixels), depth_scale (float, mm per depth
        unit; 1.0 when absent).
    """
    c = load_json(path)
    if not isinstance(c, dict):
        raise _err(path, "", f"expected a JSON object, got {type(c).__name__}")
    fx, fy, cx, cy = (_number(_field(c, k, path, ""), path, "", k) for k in ("fx", "fy", "cx", "cy"))
    width = _number(_field(c, "width", path, ""), path, "", "width", integer=True)
    height = _number(_field(c, "height", path, ""), path, "", "height", integer=True)
    depth_scale = _number(c.get("depth_scale", 1.0), path, "", "depth_scale")
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return {"K": K, "width": width, "height": height, "depth_scale": depth_scale}


def save_camera(path, camera: dict) -> None:
    """Saves ``camera.json`` from a dict like :func:`load_camera` returns (K's skew must be 0)."""
    K = np.asarray(camera["K"], dtype=np.float64)
    if K.shape != (3, 3) or K[0, 1] != 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError(f"K: expected a (3, 3) pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    save_json(
        path,
        {
            "cx": float(K[0, 2]),
            "cy": float(K[1, 2]),
            "fx": float(K[0, 0]),
            "fy": float(K[1, 1]),
            "width": int(camera["width"]),
            "height": int(camera["height"]),
            "depth_scale": float(camera.get("depth_scale", 1.0)),
        },
    )


# ----------------------------------------------------------------------------------------------
# scene_gt.json, scene_camera.json, scene_gt_info.json
# ----------------------------------------------------------------------------------------------


def _image_list(value, path, im_id: int) -> list:
    if not isinstance(value, list):
        raise _err(path, f"image {im_id}", f"expected a list of instances, got {type(value).__name__}")
    return value


def load_scene_gt(path) -> dict[int, list[dict]]:
    """Loads ``scene_gt.json``: the ground-truth poses of one scene.

    Returns:
        {im_id: [{"obj_id": int, "cam_R_m2c": (3, 3) float64 (as stored, not re-orthonormalised),
        "cam_t_m2c": (3,) float64 mm}, ...]} sorted by im_id; list index = inst_id.
    """
    content = _int_keyed(load_json(path), path, "image")
    out = {}
    for im_id, gts in content.items():
        items = []
        for k, gt in enumerate(_image_list(gts, path, im_id)):
            where = f"image {im_id}, instance {k}"
            items.append(
                {
                    "obj_id": _number(_field(gt, "obj_id", path, where), path, where, "obj_id", integer=True),
                    "cam_R_m2c": _numbers(_field(gt, "cam_R_m2c", path, where), 9, path, where, "cam_R_m2c").reshape(
                        3, 3
                    ),
                    "cam_t_m2c": _numbers(_field(gt, "cam_t_m2c", path, where), 3, path, where, "cam_t_m2c"),
                }
            )
        out[im_id] = items
    return out


def save_scene_gt(path, scene_gt: dict[int, Sequence[dict]]) -> None:
    """Saves ``scene_gt.json`` from a dict like :func:`load_scene_gt` returns."""
    content = {}
    for im_id, gts in scene_gt.items():
        content[int(im_id)] = [
            {
                "cam_R_m2c": _tolist(gt["cam_R_m2c"], f"image {im_id}, instance {k}: cam_R_m2c", (3, 3), path),
                "cam_t_m2c": _tolist(gt["cam_t_m2c"], f"image {im_id}, instance {k}: cam_t_m2c", (3,), path),
                "obj_id": int(gt["obj_id"]),
            }
            for k, gt in enumerate(gts)
        ]
    save_json(path, content)


def load_scene_camera(path) -> dict[int, dict]:
    """Loads ``scene_camera.json``: per-image intrinsics (and optional world-to-camera pose).

    Returns:
        {im_id: {"cam_K": (3, 3) float64, "depth_scale": float (only if stored), "cam_R_w2c": (3, 3) and
        "cam_t_w2c": (3,) mm (only if stored)}} sorted by im_id.
    """
    content = _int_keyed(load_json(path), path, "image")
    out = {}
    for im_id, cam in content.items():
        where = f"image {im_id}"
        item = {"cam_K": _numbers(_field(cam, "cam_K", path, where), 9, path, where, "cam_K").reshape(3, 3)}
        if "depth_scale" in cam:
            item["depth_scale"] = _number(cam["depth_scale"], path, where, "depth_scale")
        if "cam_R_w2c" in cam:
            item["cam_R_w2c"] = _numbers(cam["cam_R_w2c"], 9, path, where, "cam_R_w2c").reshape(3, 3)
        if "cam_t_w2c" in cam:
            item["cam_t_w2c"] = _numbers(cam["cam_t_w2c"], 3, path, where, "cam_t_w2c")
        out[im_id] = item
    return out


def save_scene_camera(path, scene_camera: dict[int, dict]) -> None:
    """Saves ``scene_camera.json`` from a dict like :func:`load_scene_camera` returns."""
    content = {}
    for im_id, cam in scene_camera.items():
        item = {"cam_K": _tolist(cam["cam_K"], f"image {im_id}: cam_K", (3, 3), path)}
        if "depth_scale" in cam:
            item["depth_scale"] = float(cam["depth_scale"])
        if "cam_R_w2c" in cam:
            item["cam_R_w2c"] = _tolist(cam["cam_R_w2c"], f"image {im_id}: cam_R_w2c", (3, 3), path)
        if "cam_t_w2c" in cam:
            item["cam_t_w2c"] = _tolist(cam["cam_t_w2c"], f"image {im_id}: cam_t_w2c", (3,), path)
        content[int(im_id)] = item
    save_json(path, content)


def load_scene_gt_info(path) -> dict[int, list[dict]]:
    """Loads ``scene_gt_info.json``: boxes and visibility of each GT instance.

    Returns:
        {im_id: [{"bbox_obj": (4,) int64, "bbox_visib": (4,) int64 ([x, y, w, h], see module doc),
        "px_count_all", "px_count_valid", "px_count_visib": int, "visib_fract": float}, ...]}.
    """
    content = _int_keyed(load_json(path), path, "image")
    out = {}
    for im_id, infos in content.items():
        items = []
        for k, info in enumerate(_image_list(infos, path, im_id)):
            where = f"image {im_id}, instance {k}"
            item = {}
            for name in ("bbox_obj", "bbox_visib"):
                item[name] = _numbers(_field(info, name, path, where), 4, path, where, name, integer=True)
            for name in ("px_count_all", "px_count_valid", "px_count_visib"):
                item[name] = _number(_field(info, name, path, where), path, where, name, integer=True)
            item["visib_fract"] = _number(_field(info, "visib_fract", path, where), path, where, "visib_fract")
            items.append(item)
        out[im_id] = items
    return out


def save_scene_gt_info(path, scene_gt_info: dict[int, Sequence[dict]]) -> None:
    """Saves ``scene_gt_info.json`` from a dict like :func:`load_scene_gt_info` returns."""
    content = {}
    for im_id, infos in scene_gt_info.items():
        content[int(im_id)] = [
            {
                "bbox_obj": [int(x) for x in info["bbox_obj"]],
                "bbox_visib": [int(x) for x in info["bbox_visib"]],
                "px_count_all": int(info["px_count_all"]),
                "px_count_valid": int(info["px_count_valid"]),
                "px_count_visib": int(info["px_count_visib"]),
                "visib_fract": float(info["visib_fract"]),
            }
            for info in infos
        ]
    save_json(path, content)


# ----------------------------------------------------------------------------------------------
# models_info.json, test targets
# ----------------------------------------------------------------------------------------------


def load_models_info(path) -> dict[int, dict]:
    """Loads ``models_info.json``.

    Returns:
        {obj_id: {"diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z": float (mm),
        "symmetries_discrete": (S, 4, 4) float64 row-major transforms, translation in mm (only if stored),
        "symmetries_continuous": [{"axis": (3,), "offset": (3,) mm}, ...] (only if stored)}}.
        The semantics of the symmetries are in :func:`pymeshpose.data.objects.symmetry_transforms`.
    """
    content = _int_keyed(load_json(path), path, "object")
    out = {}
    for obj_id, info in content.items():
        where = f"object {obj_id}"
        item = {name: _number(_field(info, name, path, where), path, where, name) for name in _MODELS_INFO_NUMBERS}
        if "symmetries_discrete" in info:
            syms = info["symmetries_discrete"]
            if not isinstance(syms, list):
                raise _err(path, where, f"'symmetries_discrete' expected a list, got {type(syms).__name__}")
            mats = [
                _numbers(s, 16, path, f"{where}, discrete symmetry {k}", "symmetries_discrete").reshape(4, 4)
                for k, s in enumerate(syms)
            ]
            for k, m in enumerate(mats):
                if not np.allclose(m[3], [0, 0, 0, 1]):
                    raise _err(
                        path,
                        f"{where}, discrete symmetry {k}",
                        f"'symmetries_discrete' expected last row [0, 0, 0, 1], got {m[3].tolist()}",
                    )
            item["symmetries_discrete"] = np.stack(mats) if mats else np.zeros((0, 4, 4))
        if "symmetries_continuous" in info:
            syms = info["symmetries_continuous"]
            if not isinstance(syms, list):
                raise _err(path, where, f"'symmetries_continuous' expected a list, got {type(syms).__name__}")
            conts = []
            for k, s in enumerate(syms):
                w = f"{where}, continuous symmetry {k}"
                axis = _numbers(_field(s, "axis", path, w), 3, path, w, "axis")
                if np.linalg.norm(axis) == 0:
                    raise _err(path, w, "'axis' expected a non-zero vector, got [0, 0, 0]")
                conts.append({"axis": axis, "offset": _numbers(_field(s, "offset", path, w), 3, path, w, "offset")})
            item["symmetries_continuous"] = conts
        out[obj_id] = item
    return out


def save_models_info(path, models_info: dict[int, dict]) -> None:
    """Saves ``models_info.json`` from a dict like :func:`load_models_info` returns."""
    content = {}
    for obj_id, info in models_info.items():
        missing = [name for name in _MODELS_INFO_NUMBERS if name not in info]
        if missing:
            raise ValueError(
                f"models_info[{obj_id}]: missing '{missing[0]}' (needed: {', '.join(_MODELS_INFO_NUMBERS)})"
            )
        item = {name: float(info[name]) for name in _MODELS_INFO_NUMBERS}
        if "symmetries_discrete" in info:
            mats = np.asarray(info["symmetries_discrete"], dtype=np.float64).reshape(-1, 16)
            item["symmetries_discrete"] = [
                _tolist(m, f"object {obj_id}: symmetries_discrete", (16,), path) for m in mats
            ]
        if "symmetries_continuous" in info:
            item["symmetries_continuous"] = [
                {
                    "axis": _tolist(s["axis"], f"object {obj_id}: axis", (3,), path),
                    "offset": _tolist(s["offset"], f"object {obj_id}: offset", (3,), path),
                }
                for s in info["symmetries_continuous"]
            ]
        content[int(obj_id)] = item
    save_json(path, content)


def load_targets(path) -> list[dict]:
    """Loads a BOP targets file (e.g. ``test_targets_bop19.json``).

    Returns:
        [{"scene_id", "im_id", "obj_id", "inst_count": int}, ...] in file order: ``inst_count``
        instances of ``obj_id`` are to be localised in that image.
    """
    content = load_json(path)
    if not isinstance(content, list):
        raise _err(path, "", f"expected a JSON list of targets, got {type(content).__name__}")
    out = []
    for k, t in enumerate(content):
        where = f"target {k}"
        item = {
            n: _number(_field(t, n, path, where), path, where, n, integer=True)
            for n in ("scene_id", "im_id", "obj_id", "inst_count")
        }
        if item["inst_count"] < 1:
            raise _err(path, where, f"'inst_count' expected >= 1, got {item['inst_count']}")
        out.append(item)
    return out


def save_targets(path, targets: Sequence[dict]) -> None:
    """Saves a targets file from a list like :func:`load_targets` returns."""
    save_json(path, [{n: int(t[n]) for n in ("im_id", "inst_count", "obj_id", "scene_id")} for t in targets])


# ----------------------------------------------------------------------------------------------
# Images
# ----------------------------------------------------------------------------------------------


def _imread(path, flags: int) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file not found")
    # imdecode on the bytes instead of imread: imread silently returns None on unicode paths too
    try:
        im = cv2.imdecode(np.fromfile(str(path), dtype=np.uint8), flags)
    except cv2.error:  # an empty file fails OpenCV's assertion instead of returning None
        im = None
    if im is None:
        raise ValueError(f"{path}: cannot decode the image (corrupt or unsupported format)")
    return im


def _imencode(path, im: np.ndarray, params: Sequence[int] = ()) -> bytes:
    ext = Path(path).suffix.lower()
    if ext not in _RGB_EXTS:
        raise ValueError(f"{path}: expected an image extension in {_RGB_EXTS}, got {ext!r}")
    ok, buf = cv2.imencode(ext, im, list(params))
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode an image of shape {im.shape}, dtype {im.dtype}")
    return buf.tobytes()


def load_image(path) -> np.ndarray:
    """Loads a colour image as RGB.

    Returns:
        (H, W, 3) uint8 RGB; a grey-level file is replicated to the three channels, 16-bit files are scaled
        to 8 bits (value // 257).
    """
    im = _imread(path, cv2.IMREAD_UNCHANGED)
    if im.dtype == np.uint16:
        im = (im // 257).astype(np.uint8)
    if im.dtype != np.uint8:
        raise ValueError(f"{path}: expected an 8- or 16-bit image, got dtype {im.dtype}")
    if im.ndim == 2:
        return np.repeat(im[:, :, None], 3, axis=2)
    if im.shape[2] == 4:
        return cv2.cvtColor(im, cv2.COLOR_BGRA2RGB)
    if im.shape[2] == 3:
        return cv2.cvtColor(im, cv2.COLOR_BGR2RGB)
    if im.shape[2] == 1:
        return np.repeat(im, 3, axis=2)
    raise ValueError(f"{path}: expected 1, 3 or 4 channels, got {im.shape[2]}")


def save_image(path, image: np.ndarray, jpg_quality: int = 95) -> None:
    """Saves an RGB image (format from the extension: .png lossless, .jpg with ``jpg_quality``), atomically.

    Args:
        image: (H, W, 3) uint8 RGB, or (H, W) uint8 grey.
    """
    im = np.asarray(image)
    if im.dtype != np.uint8 or not (im.ndim == 2 or (im.ndim == 3 and im.shape[2] == 3)):
        raise ValueError(f"image: expected (H, W, 3) or (H, W) uint8, got shape {im.shape}, dtype {im.dtype}")
    if im.ndim == 3:
        im = cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpg_quality)] if Path(path).suffix.lower() in (".jpg", ".jpeg") else []
    atomic_write_bytes(path, _imencode(path, im, params))


def load_mask(path) -> np.ndarray:
    """Loads a BOP mask (PNG, 0 = background, 255 = object).

    Returns:
        (H, W) bool, True on the object.
    """
    m = _imread(path, cv2.IMREAD_UNCHANGED)
    if m.ndim == 3:
        m = m[:, :, 0]
    return m > 0


def save_mask(path, mask: np.ndarray) -> None:
    """Saves a (H, W) bool mask as an 8-bit PNG (0 / 255), atomically."""
    m = np.asarray(mask)
    if m.ndim != 2 or m.dtype != np.bool_:
        raise ValueError(f"mask: expected (H, W) bool, got shape {m.shape}, dtype {m.dtype}")
    if Path(path).suffix.lower() != ".png":
        raise ValueError(f"{path}: masks are saved as .png (lossless), got {Path(path).suffix!r}")
    atomic_write_bytes(path, _imencode(path, m.astype(np.uint8) * 255))


def load_depth(path) -> np.ndarray:
    """Loads a depth image as stored.

    Returns:
        (H, W) float32 in depth units; millimetres = value * depth_scale (scene_camera.json), 0 = no depth.
    """
    d = _imread(path, cv2.IMREAD_UNCHANGED)
    if d.ndim != 2:
        raise ValueError(f"{path}: expected a single-channel depth image, got shape {d.shape}")
    return d.astype(np.float32)


def save_depth(path, depth: np.ndarray) -> None:
    """Saves a depth image as a 16-bit PNG, rounding to integer depth units, atomically.

    Args:
        depth: (H, W) float or integer, in depth units (mm / depth_scale), in [0, 65535].
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ValueError(f"depth: expected shape (H, W), got {d.shape}")
    if Path(path).suffix.lower() != ".png":
        raise ValueError(f"{path}: depth is saved as 16-bit .png, got {Path(path).suffix!r}")
    d = np.round(d.astype(np.float64))
    if not np.isfinite(d).all() or (d.size and (d.min() < 0 or d.max() > 65535)):
        raise ValueError(
            "depth: expected finite values in [0, 65535] depth units after rounding, got "
            f"[{np.nanmin(d) if d.size else 0}, {np.nanmax(d) if d.size else 0}]"
        )
    atomic_write_bytes(path, _imencode(path, d.astype(np.uint16)))


# ----------------------------------------------------------------------------------------------
# BOP results CSV (bop19 format)
# ----------------------------------------------------------------------------------------------

_RESULTS_HEADER = "scene_id,im_id,obj_id,score,R,t,time"


def load_bop_results(path) -> list[dict]:
    """Loads pose estimates in the BOP19 CSV format.

    Each line: ``scene_id,im_id,obj_id,score,R,t,time`` with R 9 space-separated numbers (row-major), t 3
    numbers (mm), time in seconds (-1 when unknown; the same for all estimates of one image). The header
    line is optional.

    Returns:
        [{"scene_id", "im_id", "obj_id": int, "score": float, "R": (3, 3) float64, "t": (3,) float64 mm,
        "time": float s}, ...] in file order.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file not found")
    rows = []
    with open(path, encoding="utf-8") as f:
        for line_no, line in enumerate(f, start=1):
            line = line.strip()
            if not line or (line_no == 1 and line.replace(" ", "") == _RESULTS_HEADER):
                continue
            where = f"line {line_no}"
            elems = line.split(",")
            if len(elems) != 7:
                raise _err(path, where, f"expected 7 comma-separated fields ({_RESULTS_HEADER}), got {len(elems)}")
            try:
                ints = [int(e) for e in elems[:3]]
                score, time = float(elems[3]), float(elems[6])
                R = [float(x) for x in elems[4].split()]
                t = [float(x) for x in elems[5].split()]
            except ValueError as e:
                raise _err(path, where, f"cannot parse a number ({e})") from None
            if len(R) != 9:
                raise _err(path, where, f"'R' expected 9 numbers, got {len(R)}")
            if len(t) != 3:
                raise _err(path, where, f"'t' expected 3 numbers, got {len(t)}")
            if not all(math.isfinite(x) for x in R + t + [score, time]):
                raise _err(path, where, "expected finite numbers, got NaN or inf")
            rows.append(
                {
                    "scene_id": ints[0],
                    "im_id": ints[1],
                    "obj_id": ints[2],
                    "score": score,
                    "R": np.array(R).reshape(3, 3),
                    "t": np.array(t),
                    "time": time,
                }
            )
    return rows


def save_bop_results(path, rows: Sequence[dict]) -> None:
    """Saves pose estimates in the BOP19 CSV format (see :func:`load_bop_results`), atomically.

    Args:
        rows: dicts with scene_id, im_id, obj_id (int), score (float), R (3, 3), t (3,) mm, and optionally
            time (s; -1 when absent). Numbers are written with ``repr`` precision, so a round trip is exact.
    """
    lines = [_RESULTS_HEADER]
    for k, r in enumerate(rows):
        R = _tolist(r["R"], f"rows[{k}]: R", (3, 3))
        t = _tolist(r["t"], f"rows[{k}]: t", (3,))
        score, time = float(r["score"]), float(r.get("time", -1.0))
        if not (math.isfinite(score) and math.isfinite(time)):
            raise ValueError(f"rows[{k}]: expected a finite score and time, got {score}, {time}")
        lines.append(
            f"{int(r['scene_id'])},{int(r['im_id'])},{int(r['obj_id'])},{score!r},"
            f"{' '.join(map(repr, R))},{' '.join(map(repr, t))},{time!r}"
        )
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode("utf-8"))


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
