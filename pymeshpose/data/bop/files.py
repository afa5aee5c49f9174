"""The BOP JSON files: camera.json, scene_gt / scene_camera / scene_gt_info, models_info, test targets."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pymeshpose._io import atomic_write_bytes
from pymeshpose.data.bop._validate import (
    _MODELS_INFO_NUMBERS,
    _err,
    _field,
    _int_keyed,
    _number,
    _numbers,
    _tolist,
)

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
    return camera_from_json(load_json(path), path)


def camera_from_json(c, path) -> dict:
    """:func:`load_camera` of a ``camera.json`` already read (``path``: the file, for the messages)."""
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
