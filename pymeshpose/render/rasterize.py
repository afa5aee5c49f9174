"""Z-buffer rasteriser: RGB, depth and instance-id images of posed triangle meshes, on the CPU.

Conventions (BOP / OpenCV pinhole):

* A pose maps model to camera, ``x_cam = R @ x_model + t`` (millimetres).
* ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` with ``fx, fy > 0``; a camera-frame point
  ``(x, y, z)`` projects to ``u = (fx x + s y) / z + cx``, ``v = fy y / z + cy``.
* Pixel ``(row i, column j)`` has its centre at ``(u, v) = (j, i)``: integer coordinates are pixel
  centres. With ``origin = (ox, oy)`` the canvas pixel ``(i, j)`` is the image pixel ``(i + oy, j + ox)``.
* Coverage: a pixel belongs to a triangle iff its centre lies inside the projected triangle; a centre
  exactly on an edge belongs to the triangle for which that edge is a top or left edge, so triangles
  that share an edge neither overlap nor leave gaps. Vertices snap to 1/256 px (as on GPUs).
* Both sides of every face are drawn (BOP meshes are not consistently oriented), and lighting is
  two-sided: ``shade = ambient + diffuse * |n . l|`` with ``n`` the unit surface normal and ``l`` the
  unit light direction in the camera frame.
* Triangles crossing the plane ``z = near`` are clipped in the camera frame, the part in front kept.
* Depth is the camera-frame ``z`` of the nearest surface (not the distance along the ray), from
  ``1 / z`` interpolated linearly in the image (perspective-correct); 0 where nothing is drawn, as in
  BOP depth images. Colours and normals are interpolated perspective-correctly too.

The work is done by the C++ core with the GIL released, into numpy arrays allocated here (or
passed in with ``out=``). Large frames (at least 32768 faces or 2^20 pixels) use the threads set by
``pymeshpose.set_num_threads``, each drawing interleaved blocks of rows; the images do not depend on
the thread count.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pymeshpose import _core
from pymeshpose._checks import check_memory, check_pinhole
from pymeshpose.geometry.boxes import mask_to_bop

#: Largest accepted image side in pixels; larger requests raise ValueError instead of exhausting memory.
MAX_SIDE = 16384
#: Largest accepted pixel count (height * width) of one image, 2^26 (8192 x 8192).
MAX_PIXELS = 1 << 26
#: Largest accepted |origin| coordinate in pixels.
MAX_ORIGIN = 1 << 24
#: Names of the images ``render`` can produce.
OUTPUTS = ("rgb", "depth", "ids")

_VERTEX_DTYPES = (np.float32, np.float64)


@dataclass(frozen=True, eq=False)
class RenderObject:
    """A triangle mesh in a pose, as ``render`` takes it (numpy arrays or CPU torch tensors).

    Attributes:
        vertices: (V, 3) float32 or float64, millimetres, model frame. The dtype sets the precision
            of the camera transform; every object of one call must share it.
        faces: (F, 3) int64 indices into ``vertices``, either winding.
        R: (3, 3) float, rotation model -> camera.
        t: (3,) float, millimetres, camera frame; ``x_cam = R @ x_model + t``.
        colors: (V, 3) or (V, 4) per-vertex colour, uint8 in [0, 255] or float in [0, 1] (RGB; a fourth
            alpha column is ignored, so trimesh's ``visual.vertex_colors`` can be passed as is).
            None: white.
        normals: (V, 3) float per-vertex normals, model frame (rotated by R, renormalised after
            interpolation), for smooth shading. None: flat shading with the face normals.
    """

    vertices: Any
    faces: Any
    R: Any
    t: Any
    colors: Any = None
    normals: Any = None


@dataclass(frozen=True, eq=False)
class Rendering:
    """Images produced by ``render``; an image not asked for is None.

    Attributes:
        rgb: (H, W, 3) uint8, ``round(255 * clip(colour * shade, 0, 1))``, ``background`` where empty.
        depth: (H, W) float32, millimetres, camera-frame z of the nearest surface, 0 where empty.
        ids: (H, W) int32, index in ``objects`` of the nearest object, -1 where empty.
    """

    rgb: np.ndarray | None
    depth: np.ndarray | None
    ids: np.ndarray | None


@dataclass(frozen=True, eq=False)
class Masks:
    """Full and visible object masks with the per-instance statistics of BOP's ``scene_gt_info``.

    The full silhouette is that of the object rendered alone; its pixel count and box cover BOP's
    enlarged canvas (columns [-W, 2W), rows [-H, 2H)), so the part outside the image counts, as in
    BOP. Visibility is mutual occlusion among the objects given (not against a measured depth image).

    Attributes:
        full: (N, H, W) bool, object k alone, inside the image.
        visible: (N, H, W) bool, pixels where object k is the nearest surface (``ids == k``).
        px_count_all: (N,) int64, pixels of the full silhouette, including outside the image.
        px_count_visib: (N,) int64, pixels of ``visible[k]``.
        visib_fract: (N,) float64, ``px_count_visib / px_count_all`` (0 where ``px_count_all == 0``).
        bbox_obj: (N, 4) int64, ``[x, y, w, h]`` of the full silhouette in image pixels (may reach
            outside the image), BOP's convention ``w = x_max - x_min`` (no +1); -1s when empty
            (BOP's script also writes -1s when nothing is visible; this keeps the silhouette's box).
        bbox_visib: (N, 4) int64, the same for the visible mask.
    """

    full: np.ndarray
    visible: np.ndarray
    px_count_all: np.ndarray
    px_count_visib: np.ndarray
    visib_fract: np.ndarray
    bbox_obj: np.ndarray
    bbox_visib: np.ndarray

    def gt_info(self) -> list[dict]:
        """The statistics as BOP ``scene_gt_info`` entries, one dict per object.

        ``px_count_valid`` (which needs a measured depth image) is left out.
        """
        return [
            {
                "bbox_obj": [int(x) for x in self.bbox_obj[k]],
                "bbox_visib": [int(x) for x in self.bbox_visib[k]],
                "px_count_all": int(self.px_count_all[k]),
                "px_count_visib": int(self.px_count_visib[k]),
                "visib_fract": float(self.visib_fract[k]),
            }
            for k in range(len(self.px_count_all))
        ]


def _fmt_shape(shape: Sequence) -> str:
    items = [str(d) for d in shape]
    return "(" + ", ".join(items) + ("," if len(items) == 1 else "") + ")"


def _to_numpy(x, name: str) -> np.ndarray:
    if isinstance(x, np.ndarray):
        return x
    if isinstance(x, torch.Tensor):
        if x.device.type != "cpu":
            raise ValueError(f"{name}: expected a CPU tensor or a numpy array, got a tensor on {x.device}")
        return x.detach().numpy()
    raise TypeError(f"{name}: expected a numpy array or a CPU torch tensor, got {type(x).__name__}")


def _check_shape(a: np.ndarray, name: str, shape: Sequence[int | str]) -> None:
    ok = a.ndim == len(shape) and all(not isinstance(s, int) or a.shape[i] == s for i, s in enumerate(shape))
    if not ok:
        raise ValueError(f"{name}: expected shape {_fmt_shape(shape)}, got {_fmt_shape(a.shape)}")


def _small_float(x, name: str, shape: Sequence[int]) -> np.ndarray:
    """A small float parameter (R, t, K, light) as a float64 array; lists are accepted."""
    if isinstance(x, (np.ndarray, torch.Tensor)):
        a = _to_numpy(x, name)
        if not np.issubdtype(a.dtype, np.floating):
            raise TypeError(f"{name}: expected a float dtype, got {a.dtype}")
    else:
        try:
            a = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError(f"{name}: expected an array of floats, got {type(x).__name__}") from None
    _check_shape(a, name, shape)
    return np.ascontiguousarray(a, dtype=np.float64)


def _check_K(K) -> np.ndarray:
    """The package's pinhole rule (:func:`pymeshpose._checks.check_pinhole`), then the rasterizer's
    form ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` with fx, fy > 0; the last row is then exact."""
    k = check_pinhole(_small_float(K, "K", (3, 3))).copy()  # the last row is set below: not the caller's array
    if not (k[0, 0] > 0 and k[1, 1] > 0 and k[1, 0] == 0):
        raise ValueError(
            f"K: expected a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {k.tolist()}"
        )
    k[2] = (0.0, 0.0, 1.0)
    return k


def _check_int(x, name: str, lo: int, hi: int) -> int:
    if not isinstance(x, numbers.Integral) or isinstance(x, bool):
        raise TypeError(f"{name}: expected an integer, got {type(x).__name__}")
    if not lo <= int(x) <= hi:
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}], got {int(x)}")
    return int(x)


def _check_size(height, width) -> tuple[int, int]:
    height = _check_int(height, "height", 1, MAX_SIDE)
    width = _check_int(width, "width", 1, MAX_SIDE)
    if height * width > MAX_PIXELS:
        raise ValueError(
            f"height * width: expected at most {MAX_PIXELS} pixels (MAX_PIXELS), got {height} * {width} = "
            f"{height * width}"
        )
    return height, width


def _check_nonneg(x, name: str) -> float:
    if not isinstance(x, numbers.Real) or isinstance(x, bool):
        raise TypeError(f"{name}: expected a real number, got {type(x).__name__}")
    if not (np.isfinite(x) and x >= 0):
        raise ValueError(f"{name}: expected a finite value >= 0, got {x}")
    return float(x)


def _check_near(near) -> float:
    near = _check_nonneg(near, "near")
    if near <= 0:
        raise ValueError(f"near: expected a finite value > 0, got {near}")
    return near


def _as_objects(objects) -> list[RenderObject]:
    if isinstance(objects, RenderObject):
        return [objects]
    if isinstance(objects, (str, bytes)) or not isinstance(objects, Iterable):
        raise TypeError(f"objects: expected a RenderObject or a sequence of them, got {type(objects).__name__}")
    objects = list(objects)
    for k, o in enumerate(objects):
        if not isinstance(o, RenderObject):
            raise TypeError(f"objects[{k}]: expected a RenderObject, got {type(o).__name__}")
    return objects


@dataclass
class _Packed:
    vertices: np.ndarray
    faces: np.ndarray
    vertex_offsets: np.ndarray
    face_offsets: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray
    colors: np.ndarray | None
    normals: np.ndarray | None
    smooth: np.ndarray | None


def _pack(objects: list[RenderObject]) -> _Packed:
    """Validates the objects and packs them back to back for the core."""
    vertices, faces, colors, normals, Rs, ts = [], [], [], [], [], []
    dtype = None
    for k, o in enumerate(objects):
        name = f"objects[{k}]"
        v = _to_numpy(o.vertices, f"{name}.vertices")
        if v.dtype not in _VERTEX_DTYPES:
            raise TypeError(f"{name}.vertices: expected dtype float32 or float64, got {v.dtype}")
        if dtype is None:
            dtype = v.dtype
        elif v.dtype != dtype:
            raise TypeError(f"{name}.vertices: expected dtype {dtype} (that of objects[0].vertices), got {v.dtype}")
        _check_shape(v, f"{name}.vertices", ("V", 3))
        f = _to_numpy(o.faces, f"{name}.faces")
        if f.dtype != np.int64:
            raise TypeError(f"{name}.faces: expected dtype int64, got {f.dtype}")
        _check_shape(f, f"{name}.faces", ("F", 3))
        n = v.shape[0]
        c = None
        if o.colors is not None:
            c = _to_numpy(o.colors, f"{name}.colors")
            if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4):
                raise ValueError(f"{name}.colors: expected shape ({n}, 3) or ({n}, 4), got {_fmt_shape(c.shape)}")
            if c.dtype == np.uint8:
                c = c[:, :3].astype(dtype) / dtype.type(255)
            elif np.issubdtype(c.dtype, np.floating):
                c = c[:, :3].astype(dtype, copy=False)
            else:
                raise TypeError(f"{name}.colors: expected dtype uint8 or a float dtype, got {c.dtype}")
        nrm = None
        if o.normals is not None:
            nrm = _to_numpy(o.normals, f"{name}.normals")
            if not np.issubdtype(nrm.dtype, np.floating):
                raise TypeError(f"{name}.normals: expected a float dtype, got {nrm.dtype}")
            _check_shape(nrm, f"{name}.normals", (n, 3))
            nrm = nrm.astype(dtype, copy=False)
        vertices.append(v)
        faces.append(f)
        colors.append(c)
        normals.append(nrm)
        Rs.append(_small_float(o.R, f"{name}.R", (3, 3)))
        ts.append(_small_float(o.t, f"{name}.t", (3,)))
    if dtype is None:
        dtype = np.dtype(np.float32)
    nv = np.array([v.shape[0] for v in vertices], dtype=np.int64)
    nf = np.array([f.shape[0] for f in faces], dtype=np.int64)

    def cat(parts, fill, dt):
        """Concatenates (n_k, 3) parts, a None part becoming rows of ``fill``."""
        if len(parts) == 1:
            return np.ascontiguousarray(parts[0], dtype=dt)
        if not parts:
            return np.zeros((0, 3), dt)
        # concatenate keeps the inputs' memory order: Fortran-ordered parts would give a Fortran result
        return np.ascontiguousarray(
            np.concatenate([p if p is not None else np.full((m, 3), fill, dt) for p, m in zip(parts, nv)])
        )

    any_normals = any(n is not None for n in normals)
    return _Packed(
        vertices=cat(vertices, 0, dtype),
        faces=cat(faces, 0, np.int64),
        vertex_offsets=np.concatenate([[0], np.cumsum(nv)]).astype(np.int64),
        face_offsets=np.concatenate([[0], np.cumsum(nf)]).astype(np.int64),
        rotations=np.stack(Rs) if Rs else np.zeros((0, 3, 3)),
        translations=np.stack(ts) if ts else np.zeros((0, 3)),
        colors=cat(colors, 1, dtype) if any(c is not None for c in colors) else None,
        normals=cat(normals, 0, dtype) if any_normals else None,
        smooth=np.array([n is not None for n in normals], dtype=np.uint8) if any_normals else None,
    )


def _check_outputs(outputs) -> set[str]:
    if isinstance(outputs, str):
        outputs = (outputs,)
    try:
        names = list(outputs)
    except TypeError:
        raise TypeError(f"outputs: expected a sequence of names from {OUTPUTS}, got {type(outputs).__name__}") from None
    for n in names:
        if n not in OUTPUTS:
            raise ValueError(f"outputs: expected names from {OUTPUTS}, got {n!r}")
    return set(names)


def _check_background(background) -> np.ndarray:
    try:
        b = np.asarray(background)
    except (TypeError, ValueError):
        raise TypeError(f"background: expected 3 integers in [0, 255], got {background!r}") from None
    if b.shape != (3,) or not np.issubdtype(b.dtype, np.integer) or b.min() < 0 or b.max() > 255:
        raise ValueError(f"background: expected 3 integers in [0, 255], got {background!r}")
    return b.astype(np.uint8)


def _output(out: Rendering | None, name: str, shape: tuple, dtype) -> np.ndarray:
    """A fresh output array, or the one of ``out`` after checking it."""
    if out is None:
        return np.empty(shape, dtype)
    if not isinstance(out, Rendering):
        raise TypeError(f"out: expected a Rendering, got {type(out).__name__}")
    a = getattr(out, name)
    if not isinstance(a, np.ndarray):
        raise TypeError(f"out.{name}: expected a numpy array, got {type(a).__name__}")
    if a.shape != shape or a.dtype != dtype or not a.flags.c_contiguous or not a.flags.writeable:
        raise ValueError(
            f"out.{name}: expected a writeable C-contiguous {np.dtype(dtype)} array of shape {_fmt_shape(shape)}, "
            f"got {a.dtype} {_fmt_shape(a.shape)}"
            + ("" if a.flags.c_contiguous else " not contiguous")
            + ("" if a.flags.writeable else " read-only")
        )
    return a


def render(
    objects: RenderObject | Sequence[RenderObject],
    K,
    height: int,
    width: int,
    *,
    outputs: Sequence[str] = OUTPUTS,
    near: float = 1.0,
    light=(0.0, 0.0, -1.0),
    ambient: float = 0.3,
    diffuse: float = 0.7,
    background=(0, 0, 0),
    origin: tuple[int, int] = (0, 0),
    out: Rendering | None = None,
) -> Rendering:
    """Renders posed triangle meshes into one image with a z-buffer (conventions: module docstring).

    Objects are drawn in order; where two surfaces are at exactly the same depth the first stays.

    Args:
        objects: a ``RenderObject`` or a sequence of them (object k gets id k). Empty meshes are allowed.
        K: (3, 3) float pinhole intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, ``fx, fy > 0``.
        height, width: image size in pixels, each in [1, MAX_SIDE], ``height * width <= MAX_PIXELS``.
        outputs: which of ``"rgb"``, ``"depth"``, ``"ids"`` to compute (fewer is faster).
        near: millimetres > 0; surfaces with camera-frame ``z < near`` are clipped away.
        light: (3,) float, direction towards the light in the camera frame (normalised here); the
            default (0, 0, -1) points from the scene back to the camera (head-on light).
        ambient, diffuse: weights >= 0 of ``shade = ambient + diffuse * |n . l|``; with the defaults a
            surface facing the light keeps its colour.
        background: RGB of empty pixels, 3 integers in [0, 255].
        origin: (ox, oy) integer image pixel of the output's pixel (0, 0): renders the window
            columns [ox, ox + width), rows [oy, oy + height) of the image of intrinsics K, exactly.
        out: a ``Rendering`` whose arrays are overwritten instead of allocating new ones (for loops
            over many frames: fresh pages cost about as much as drawing a BOP object). Each output
            asked for must be there, C-contiguous, writeable, of the shape and dtype given below.

    Returns:
        ``Rendering(rgb, depth, ids)``: numpy arrays, None for an image not asked for. ``rgb``
        (H, W, 3) uint8; ``depth`` (H, W) float32 mm, camera-frame z, 0 = empty; ``ids`` (H, W) int32,
        -1 = empty.

    Raises:
        TypeError: an argument of the wrong type or dtype.
        ValueError: wrong shapes, non-finite values, face indices out of range, colours outside
            their range, a singular or non-pinhole K, or an image larger than the limits.
    """
    objs = _as_objects(objects)
    k = _check_K(K)
    height, width = _check_size(height, width)
    wanted = _check_outputs(outputs)
    near = _check_near(near)
    light = _small_float(light, "light", (3,))
    if not (np.isfinite(light).all() and np.abs(light).sum() > 0):
        raise ValueError(f"light: expected a finite non-zero direction, got {light.tolist()}")
    ambient = _check_nonneg(ambient, "ambient")
    diffuse = _check_nonneg(diffuse, "diffuse")
    bg = _check_background(background)
    if not (isinstance(origin, (tuple, list)) and len(origin) == 2):
        raise TypeError(f"origin: expected a pair of integers (ox, oy), got {origin!r}")
    ox = _check_int(origin[0], "origin[0]", -MAX_ORIGIN, MAX_ORIGIN)
    oy = _check_int(origin[1], "origin[1]", -MAX_ORIGIN, MAX_ORIGIN)
    p = _pack(objs)
    rgb = _output(out, "rgb", (height, width, 3), np.uint8) if "rgb" in wanted else None
    depth = _output(out, "depth", (height, width), np.float32) if "depth" in wanted else None
    ids = _output(out, "ids", (height, width), np.int32) if "ids" in wanted else None
    _core.rasterize(
        p.vertices,
        p.faces,
        p.vertex_offsets,
        p.face_offsets,
        p.rotations,
        p.translations,
        p.colors,
        p.normals,
        p.smooth,
        k,
        height,
        width,
        ox,
        oy,
        near,
        light,
        ambient,
        diffuse,
        bg,
        rgb,
        depth,
        ids,
    )
    return Rendering(rgb=rgb, depth=depth, ids=ids)


def render_masks(
    objects: RenderObject | Sequence[RenderObject], K, height: int, width: int, *, near: float = 1.0
) -> Masks:
    """Full masks (each object alone), visible masks (mutual occlusion) and BOP ``scene_gt_info`` statistics.

    One occlusion pass of all objects plus one pass per object alone; an object's lone pass covers
    only its projected bounding box (clamped to BOP's canvas of columns [-W, 2W), rows [-H, 2H)),
    so the part of the silhouette outside the image is counted as BOP does. Images with
    ``9 * height * width > MAX_PIXELS`` count the silhouette inside the image only.

    Args:
        objects: a ``RenderObject`` or a sequence of them (colours and normals are not used).
        K: (3, 3) float pinhole intrinsics (see ``render``).
        height, width: image size in pixels (limits as in ``render``).
        near: millimetres > 0, the clipping plane (see ``render``).

    Returns:
        ``Masks`` (see its docstring); ``Masks.gt_info()`` gives BOP ``scene_gt_info`` entries.

    Raises:
        TypeError, ValueError: as ``render``; ValueError also when the (N, H, W) masks would need more
            than the machine's memory.
    """
    objs = _as_objects(objects)
    k = _check_K(K)
    height, width = _check_size(height, width)
    near = _check_near(near)
    n = len(objs)
    check_memory(2 * n * height * width, "objects", f"the masks of {n} objects of {height} x {width} pixels")
    ids = render(objs, k, height, width, outputs=("ids",), near=near).ids
    full = np.zeros((n, height, width), bool)
    visible = np.zeros((n, height, width), bool)
    px_all = np.zeros(n, np.int64)
    bbox_obj = np.full((n, 4), -1, np.int64)
    for i, obj in enumerate(objs):
        visible[i] = ids == i
        x0, x1, y0, y1 = -width, 2 * width - 1, -height, 2 * height - 1  # BOP's canvas, inclusive
        v = _to_numpy(obj.vertices, f"objects[{i}].vertices")
        if v.shape[0] == 0 or _to_numpy(obj.faces, f"objects[{i}].faces").shape[0] == 0:
            continue
        cam = v.astype(np.float64) @ _small_float(obj.R, "R", (3, 3)).T + _small_float(obj.t, "t", (3,))
        if 9 * height * width > MAX_PIXELS:  # BOP's canvas too large: count inside the image only
            x0, x1, y0, y1 = 0, width - 1, 0, height - 1
        if (cam[:, 2] >= near).all():
            u = (k[0, 0] * cam[:, 0] + k[0, 1] * cam[:, 1]) / cam[:, 2] + k[0, 2]
            w = k[1, 1] * cam[:, 1] / cam[:, 2] + k[1, 2]
            # One pixel of margin covers vertex snapping (1/256 px).
            x0, x1 = max(x0, int(np.floor(u.min())) - 1), min(x1, int(np.ceil(u.max())) + 1)
            y0, y1 = max(y0, int(np.floor(w.min())) - 1), min(y1, int(np.ceil(w.max())) + 1)
        if x0 > x1 or y0 > y1:
            continue
        lone = render(obj, k, y1 - y0 + 1, x1 - x0 + 1, outputs=("ids",), near=near, origin=(x0, y0)).ids >= 0
        px_all[i] = lone.sum()
        bbox_obj[i] = mask_to_bop(lone, (x0, y0))
        ix0, ix1, iy0, iy1 = max(x0, 0), min(x1, width - 1), max(y0, 0), min(y1, height - 1)
        if ix0 <= ix1 and iy0 <= iy1:
            full[i, iy0 : iy1 + 1, ix0 : ix1 + 1] = lone[iy0 - y0 : iy1 - y0 + 1, ix0 - x0 : ix1 - x0 + 1]
    px_visib = visible.sum(axis=(1, 2)).astype(np.int64)
    fract = np.divide(px_visib, px_all, out=np.zeros(n, np.float64), where=px_all > 0)
    bbox_visib = np.stack([mask_to_bop(m) for m in visible]) if n else np.zeros((0, 4), np.int64)
    return Masks(
        full=full,
        visible=visible,
        px_count_all=px_all,
        px_count_visib=px_visib,
        visib_fract=fract,
        bbox_obj=bbox_obj,
        bbox_visib=bbox_visib,
    )
