"""Synthetic training data in the BOP format: rendered or cut-and-pasted objects on random backgrounds.

Two generators make one image from (seed, index) alone (:func:`image_rng`):

* :class:`RenderedScenes` (mode "render"): the target objects in random poses (:class:`PoseRanges`)
  or in the GT poses of a BOP split, other objects of the dataset and random 2D shapes in front of
  them (:class:`Occlusion`, as in LINEMOD-OCCLUSION), rendered by :mod:`pymeshpose.render` with
  random lighting (:class:`Lighting`) over a background (:class:`Backgrounds`: crops of
  photographs, or :func:`procedural_texture`). Visible masks come from the renderer's instance map
  minus the shapes.
* :class:`PastedScenes` (mode "paste"): the paper's "Cut and Paste" of real instances, cut out by
  their masks, onto random backgrounds, at their own pixels or moved by an exact camera-rotation
  homography.

:func:`run_generator` writes a generator's images into a BOP split with a pool of worker processes,
resumably; :func:`synthesize` (the ``pymeshpose synth`` command) sets the whole run up from a BOP
dataset. Online augmentation at load time is :mod:`pymeshpose.data.augment`.

Images here are (H, W, 3) uint8 RGB numpy arrays (OpenCV's BGR only at file boundaries), masks are
(H, W) bool; pixel (row i, column j) is centred at (u, v) = (j, i). Every random draw comes from the
``np.random.Generator`` passed in.

Random poses are built allocentrically: a virtual camera on a sphere around the object looks at
its model-frame origin (the centroid: BOP models are centred near it), with the model's +z axis up
in the image, then rolls about its optical axis; the object is then moved to a random pixel along
its ray, ``R = R_c R_a``, ``t = d r`` (:func:`pymeshpose.geometry.lift_pose`), which keeps its
distance and its appearance from the centroid's ray.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from pymeshpose._checks import check_pair as _check_pair
from pymeshpose._io import atomic_write_bytes
from pymeshpose.data.bop import (
    gt_info_from_masks,
    load_camera,
    load_json,
    load_models_info,
    save_image,
    save_json,
    save_mask,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
)
from pymeshpose.data.distractors import Distractors, distractor_mesh
from pymeshpose.geometry import lift_pose, ray_rotation
from pymeshpose.render import RenderObject, render, render_masks

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def _random_color(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0.0, 1.0, 3).astype(np.float32)


def _rotated_coords(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """x' = x cos(a) + y sin(a) over the pixel grid, for a random angle a; (H, W) float32."""
    a = rng.uniform(0.0, np.pi)
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    return x * np.float32(np.cos(a)) + y * np.float32(np.sin(a))


def _blend(t: np.ndarray, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    """(1 - t) c0 + t c1 for a (H, W) weight t in [0, 1]; (H, W, 3) float32."""
    # Channel by channel: numpy broadcasting over a trailing axis of 3 is several times slower.
    return np.stack([c0[c] + t * (c1[c] - c0[c]) for c in range(3)], axis=-1)


def _value_noise(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """Multi-octave value noise in [0, 1]; (H, W) float32."""
    cells = int(rng.integers(2, 9))
    octaves = int(rng.integers(3, 6))
    persistence = rng.uniform(0.35, 0.65)
    out = np.zeros((height, width), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        n = cells * 2**o
        grid = rng.random((n + 1, max(2, round(n * width / height)) + 1), dtype=np.float32)
        out += np.float32(amp) * cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= persistence
    out /= np.float32(total)
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / np.float32(max(hi - lo, 1e-6))


def procedural_texture(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A random procedural texture, used as background (or occluder fill) when no photographs are given.

    One of: value noise (multi-octave, mapped between two colours, or independent per channel),
    stripes (sine or square wave, random period 6-80 px and orientation), a linear or radial
    gradient, a checkerboard (random cell 6-64 px, rotated); with probability 1/2 a second one is
    mixed in with weight U[0.2, 0.5].

    Args:
        rng: the random generator.
        width, height: image size in pixels (>= 1).

    Returns:
        (height, width, 3) uint8 RGB.
    """
    if width < 1 or height < 1:
        raise ValueError(f"width, height: expected sizes >= 1, got {width}, {height}")
    out = _texture_layer(rng, width, height)
    if rng.random() < 0.5:
        w = np.float32(rng.uniform(0.2, 0.5))
        out = (1 - w) * out + w * _texture_layer(rng, width, height)
    return np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _texture_layer(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    kind = int(rng.integers(4))
    c0, c1 = _random_color(rng), _random_color(rng)
    if kind == 0:
        if rng.random() < 0.5:
            return _blend(_value_noise(rng, width, height), c0, c1)
        return np.stack([_value_noise(rng, width, height) for _ in range(3)], axis=-1)
    if kind == 1:
        period = rng.uniform(6.0, 80.0)
        s = 0.5 + 0.5 * np.sin(
            _rotated_coords(rng, width, height) * np.float32(2 * np.pi / period) + rng.uniform(0, 2 * np.pi)
        )
        if rng.random() < 0.5:
            s = (s > 0.5).astype(np.float32)
        return _blend(s.astype(np.float32), c0, c1)
    if kind == 2:
        if rng.random() < 0.5:
            x = _rotated_coords(rng, width, height)
        else:
            cx, cy = rng.uniform(0, width), rng.uniform(0, height)
            y_, x_ = np.mgrid[0:height, 0:width].astype(np.float32)
            x = np.hypot(x_ - np.float32(cx), y_ - np.float32(cy))
        t = (x - x.min()) / np.float32(max(float(x.max() - x.min()), 1e-6))
        return _blend(t, c0, c1)
    cell = rng.uniform(6.0, 64.0)
    a = rng.uniform(0.0, np.pi / 2)
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    xr = x * np.float32(np.cos(a)) + y * np.float32(np.sin(a))
    yr = -x * np.float32(np.sin(a)) + y * np.float32(np.cos(a))
    t = ((np.floor(xr / np.float32(cell)) + np.floor(yr / np.float32(cell))) % 2).astype(np.float32)
    return _blend(t, c0, c1)


def list_images(folder: str | Path) -> list[Path]:
    """The image files (by suffix: .jpg .jpeg .png .bmp .tif .tiff .webp) directly in ``folder``, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"backgrounds: no such folder {folder}")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ValueError(f"backgrounds: expected image files ({' '.join(IMAGE_SUFFIXES)}) in {folder}, found none")
    return files


class Backgrounds:
    """Random (width x height) backgrounds: crops of photographs, or procedural textures.

    With photographs, a background is: a file chosen uniformly; a crop of the target aspect ratio
    whose side is U[0.5, 1] times the largest such crop, at a uniform position; resized to
    (width, height); mirrored left-right with probability 1/2. Files are decoded with
    ``cv2.imread`` (colour, EXIF orientation applied; grayscale becomes 3 equal channels) and kept
    in a per-process cache, reduced (INTER_AREA) to twice the size that just covers the output
    (when larger), so huge photographs cost one decode and little memory. Without photographs,
    :func:`procedural_texture`.

    Args:
        width, height: output size in pixels.
        folder: a folder of photographs (see :func:`list_images`), or None for procedural textures.
    """

    def __init__(self, width: int, height: int, folder: str | Path | None = None):
        if width < 1 or height < 1:
            raise ValueError(f"width, height: expected sizes >= 1, got {width}, {height}")
        self.width, self.height = int(width), int(height)
        self.files = [] if folder is None else list_images(folder)
        self._cache: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.files)

    def _load(self, i: int) -> np.ndarray:
        if i not in self._cache:
            bgr = cv2.imread(str(self.files[i]), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ValueError(f"backgrounds: cv2.imread cannot decode {self.files[i]}")
            h, w = bgr.shape[:2]
            s = min(1.0, 2.0 * max(self.width / w, self.height / h))
            if s < 1.0:
                bgr = cv2.resize(bgr, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
            self._cache[i] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return self._cache[i]

    def sample(self, rng: np.random.Generator, size: tuple[int, int] | None = None) -> np.ndarray:
        """One random background, (height, width, 3) uint8 RGB; ``size`` = (width, height) overrides the default."""
        width, height = (self.width, self.height) if size is None else (int(size[0]), int(size[1]))
        if not self.files:
            return procedural_texture(rng, width, height)
        img = self._load(int(rng.integers(len(self.files))))
        h, w = img.shape[:2]
        aspect = width / height
        cw_max, ch_max = (w, w / aspect) if w / h < aspect else (h * aspect, h)
        s = rng.uniform(0.5, 1.0)
        cw, ch = max(1, int(cw_max * s)), max(1, int(ch_max * s))
        x0 = int(rng.integers(0, w - cw + 1))
        y0 = int(rng.integers(0, h - ch + 1))
        crop = img[y0 : y0 + ch, x0 : x0 + cw]
        interp = cv2.INTER_AREA if cw > width else cv2.INTER_LINEAR
        out = cv2.resize(crop, (width, height), interpolation=interp)
        if rng.random() < 0.5:
            out = out[:, ::-1]
        return np.ascontiguousarray(out)


def random_shape_mask(
    rng: np.random.Generator, width: int, height: int, center: tuple[float, float], size: float
) -> np.ndarray:
    """A random filled 2D shape: a polygon (3-8 vertices, star-shaped about the centre), an ellipse or a rectangle.

    Args:
        rng: the random generator.
        width, height: mask size in pixels.
        center: (u, v) centre of the shape in pixels (integer coordinates are pixel centres).
        size: the shape's diameter in pixels (its extent is about ``size``).

    Returns:
        (height, width) bool mask (pixels whose centre is inside the shape).
    """
    mask = np.zeros((height, width), np.uint8)
    cu, cv_ = float(center[0]), float(center[1])
    r = 0.5 * float(size)
    kind = int(rng.integers(3))
    if kind == 0:
        k = int(rng.integers(3, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        rad = r * rng.uniform(0.5, 1.0, k)
        pts = np.stack([cu + rad * np.cos(ang), cv_ + rad * np.sin(ang)], axis=1)
    elif kind == 1:
        ax = r * rng.uniform(0.4, 1.0, 2)
        phi = rng.uniform(0, 2 * np.pi)
        t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        x, y = ax[0] * np.cos(t), ax[1] * np.sin(t)
        pts = np.stack([cu + x * np.cos(phi) - y * np.sin(phi), cv_ + x * np.sin(phi) + y * np.cos(phi)], axis=1)
    else:
        hw = r * rng.uniform(0.3, 1.0, 2)
        phi = rng.uniform(0, np.pi)
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64) * hw
        c, s = np.cos(phi), np.sin(phi)
        pts = corners @ np.array([[c, s], [-s, c]]) + (cu, cv_)
    # fillPoly with 8 fractional bits: vertices at sub-pixel precision, pixel centres on integers.
    cv2.fillPoly(mask, [np.round(pts * 256).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=8)
    return mask.astype(bool)


@dataclass(frozen=True)
class PoseRanges:
    """Ranges of the random poses (uniform in each range). Defaults: the LINEMOD recipe of BOP's PBR data.

    The defaults are the camera ranges of the official BOP Challenge training renders of LINEMOD
    (BlenderProc's ``main_lm_upright``: objects upright on a plane, rotated about the vertical only;
    the camera on a shell of radius 0.35-1.5 m at elevations 5-89 degrees, at least 0.3 m from any
    object, rolled by up to +-45 degrees about its optical axis). They are a prior for objects on a
    table in general, not a fit to any test set: distance 400-1500 mm (the shell's radius, which is
    to the scene's centre, made the distance to the object: 0.3 m at least, and objects far from
    the centre), full azimuth, elevation 5-89, in-plane -45 to 45.

    The viewpoint: the camera sits at ``d (cos e cos a, cos e sin a, sin e)`` in the model frame
    (azimuth a about the model's z axis from its x axis, elevation e above its xy plane), looks at
    the origin with the model's +z axis pointing up in the image, and rolls by the in-plane angle
    (a positive angle turns the image content clockwise on screen, i.e. counter-clockwise about the
    optical axis +z: ``R_a = Rz(inplane) R_lookat``).

    Attributes:
        distance: (min, max) |t| in mm, the camera-centre to model-origin distance (400-1500 mm).
        azimuth_deg: (min, max) azimuth in degrees (full circle).
        elevation_deg: (min, max) elevation in degrees, within [-90, 90] (5-89: the upper hemisphere).
        inplane_deg: (min, max) in-plane rotation in degrees (-45 to 45).
        inside: how much of the object stays in the image: the projected centroid is drawn
            uniformly among pixels at least ``inside * r_px`` from the image border, with
            ``r_px = fx * radius / d`` the projected radius of the model's bounding sphere about
            its origin; 1 keeps that circle inside (the whole object), 0 lets the centroid reach
            the border. In [0, 1]; default 0.8 ("mostly inside").
    """

    distance: tuple[float, float] = (400.0, 1500.0)
    azimuth_deg: tuple[float, float] = (0.0, 360.0)
    elevation_deg: tuple[float, float] = (5.0, 89.0)
    inplane_deg: tuple[float, float] = (-45.0, 45.0)
    inside: float = 0.8

    def __post_init__(self):
        lo, _ = _check_pair(self.distance, "distance")
        if lo <= 0:
            raise ValueError(f"distance: expected distances > 0 (mm), got {self.distance}")
        object.__setattr__(self, "distance", _check_pair(self.distance, "distance"))
        object.__setattr__(self, "azimuth_deg", _check_pair(self.azimuth_deg, "azimuth_deg"))
        object.__setattr__(self, "elevation_deg", _check_pair(self.elevation_deg, "elevation_deg", -90.0, 90.0))
        object.__setattr__(self, "inplane_deg", _check_pair(self.inplane_deg, "inplane_deg"))
        if not (0.0 <= self.inside <= 1.0):
            raise ValueError(f"inside: expected 0 <= inside <= 1, got {self.inside}")


def look_at_rotation(azimuth: float, elevation: float, inplane: float = 0.0) -> np.ndarray:
    """Allocentric rotation ``R_a`` of a camera looking at the model origin (see :class:`PoseRanges`).

    The camera's axes in the model frame: z (forward) = -c / |c| with c = (cos e cos a, cos e sin a,
    sin e); y (image down) = the model's -z axis made orthogonal to z (the model's +y axis at the
    poles, |e| = 90 degrees); x = y x z. ``R_a = Rz(inplane) [x; y; z]`` (rows), so the model origin
    lies on the optical axis: with ``t = (0, 0, d)`` the camera sits at ``d c``.

    Args:
        azimuth, elevation, inplane: angles in radians.

    Returns:
        (3, 3) float64 rotation, model to (virtual) camera.
    """
    c = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    z = -c
    up = np.array([0.0, 0.0, 1.0])
    if abs(z @ up) > 1.0 - 1e-9:
        up = np.array([0.0, 1.0, 0.0])
    y = -(up - (up @ z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    ci, si = np.cos(inplane), np.sin(inplane)
    roll = np.array([[ci, -si, 0.0], [si, ci, 0.0], [0.0, 0.0, 1.0]])
    return roll @ np.stack([x, y, z])


def sample_pose(
    rng: np.random.Generator,
    K: np.ndarray,
    width: int,
    height: int,
    radius: float,
    ranges: PoseRanges = PoseRanges(),
) -> tuple[np.ndarray, np.ndarray]:
    """A random pose of one object (see :class:`PoseRanges` for the distribution).

    Args:
        rng: the random generator.
        K: (3, 3) pinhole intrinsics of the image.
        width, height: image size in pixels.
        radius: mm, radius of the model's bounding sphere about its origin (max vertex norm).
        ranges: the ranges to draw from.

    Returns:
        R (3, 3) float64 and t (3,) float64 in mm; ``x_cam = R @ x_model + t``.
    """
    a = np.radians(rng.uniform(*ranges.azimuth_deg))
    e = np.radians(rng.uniform(*ranges.elevation_deg))
    roll = np.radians(rng.uniform(*ranges.inplane_deg))
    d = rng.uniform(*ranges.distance)
    margin = ranges.inside * float(K[0, 0]) * radius / d
    uv = []
    for size in (width, height):
        lo, hi = margin, size - 1 - margin
        uv.append(rng.uniform(lo, hi) if lo < hi else 0.5 * (size - 1))
    R, t = lift_pose(
        torch.from_numpy(look_at_rotation(a, e, roll)),
        torch.tensor(uv, dtype=torch.float64),
        torch.tensor(d, dtype=torch.float64),
        torch.as_tensor(np.asarray(K, dtype=np.float64)),
    )
    return R.numpy(), t.numpy()


def _check_count(value, name: str) -> tuple[int, int]:
    lo, hi = _check_pair(value, name, 0)
    if lo != int(lo) or hi != int(hi):
        raise ValueError(f"{name}: expected a (min, max) pair of integers, got {value!r}")
    return int(lo), int(hi)


@dataclass(frozen=True)
class Occlusion:
    """Occluders placed in front of the targets, as in LINEMOD-OCCLUSION: other objects and 2D shapes.

    Each occluder picks a target (uniformly) and overlaps it partly: with r_t and r_o the projected
    radii of the target's and the occluder's bounding circles, the occluder's centre lands at
    ``uv_target + o (r_t + r_o) (cos phi, sin phi)`` (phi uniform, o from the offset range; o = 1:
    the circles touch, o = 0: concentric). Occluding objects are other objects of the dataset (each
    at most once per image, never a target), uniformly rotated, at ``f * d_target`` (f from
    ``object_distance``; at least their radius + 50 mm from the camera); they are annotated like any
    other instance. Shapes (:func:`random_shape_mask`, filled with a random colour, a procedural
    texture or a crop of a background photograph) are drawn on top of everything, are not
    annotated, and are removed from every visible mask.

    Attributes:
        objects: (min, max) number of occluding objects per image (uniform integer; capped by the
            number of non-target objects given).
        object_distance: (min, max) of f, the occluder's distance over its target's, in [0.05, 1].
        object_offset: (min, max) of o for occluding objects.
        shapes: (min, max) number of random 2D shapes per image.
        shape_size: (min, max) shape diameter in units of the target's projected diameter 2 r_t.
        shape_offset: (min, max) of o for shapes (r_o: half the shape's diameter).
    """

    objects: tuple[int, int] = (0, 2)
    object_distance: tuple[float, float] = (0.5, 0.85)
    object_offset: tuple[float, float] = (0.55, 1.0)
    shapes: tuple[int, int] = (0, 2)
    shape_size: tuple[float, float] = (0.3, 0.7)
    shape_offset: tuple[float, float] = (0.4, 1.0)

    def __post_init__(self):
        object.__setattr__(self, "objects", _check_count(self.objects, "objects"))
        object.__setattr__(self, "shapes", _check_count(self.shapes, "shapes"))
        object.__setattr__(self, "object_distance", _check_pair(self.object_distance, "object_distance", 0.05, 1.0))
        for name in ("object_offset", "shape_size", "shape_offset"):
            object.__setattr__(self, name, _check_pair(getattr(self, name), name, 0.0))


@dataclass(frozen=True)
class Lighting:
    """Lighting jitter at render time (the renderer's ``shade = ambient + diffuse * |n . l|``).

    The defaults keep the models' colours nearly as they are (a surface facing the light gets 0.7 to
    1.4 of its colour, one at grazing light 0.5 to 0.9): scanned models such as LINEMOD's carry the
    light of the scan in their vertex colours already (docs/usage.md has the measurement).

    Per image: ambient and diffuse uniform in their ranges; the direction towards the light makes an
    angle ``theta ~ U[0, cone_deg]`` with the direction back to the camera (0, 0, -1), at a uniform
    azimuth about it.

    Attributes:
        ambient: (min, max) ambient weight, >= 0.
        diffuse: (min, max) diffuse weight, >= 0.
        cone_deg: largest angle between the light and the camera direction, in [0, 90] degrees.
    """

    ambient: tuple[float, float] = (0.5, 0.9)
    diffuse: tuple[float, float] = (0.2, 0.5)
    cone_deg: float = 60.0

    def __post_init__(self):
        object.__setattr__(self, "ambient", _check_pair(self.ambient, "ambient", 0.0))
        object.__setattr__(self, "diffuse", _check_pair(self.diffuse, "diffuse", 0.0))
        if not (0.0 <= self.cone_deg <= 90.0):
            raise ValueError(f"cone_deg: expected an angle in [0, 90] degrees, got {self.cone_deg}")

    def sample(self, rng: np.random.Generator) -> dict:
        """Keyword arguments ``light``, ``ambient``, ``diffuse`` of :func:`pymeshpose.render.render`."""
        theta = np.radians(rng.uniform(0.0, self.cone_deg))
        phi = rng.uniform(0.0, 2 * np.pi)
        light = (np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta))
        return {"light": light, "ambient": rng.uniform(*self.ambient), "diffuse": rng.uniform(*self.diffuse)}


@dataclass(frozen=True, eq=False)
class SynthInstance:
    """One annotated object instance of a synthetic image.

    Attributes:
        obj_id: the object.
        R: (3, 3) float64, model to camera. t: (3,) float64, mm; ``x_cam = R @ x_model + t``.
        mask: (H, W) bool, full silhouette inside the image (occluded parts included).
        mask_visib: (H, W) bool, visible part (other objects and 2D shapes removed).
        gt_info: its BOP ``scene_gt_info`` entry (bbox_obj and px_count_all over BOP's enlarged
            canvas, as :class:`pymeshpose.render.Masks`; bbox_visib, px_count_visib, visib_fract
            from ``mask_visib``; px_count_valid = full-mask pixels inside the image, no depth).
    """

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    mask: np.ndarray
    mask_visib: np.ndarray
    gt_info: dict


@dataclass(frozen=True, eq=False)
class SynthImage:
    """A synthetic image with its annotations: rgb (H, W, 3) uint8 RGB, K (3, 3) float64, instances."""

    rgb: np.ndarray
    K: np.ndarray
    instances: tuple[SynthInstance, ...]


def image_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of image ``index`` of a run seeded ``seed``: independent streams per image, so an
    image does not depend on the others, on the order they are made in, or on the number of workers."""
    return np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=(int(index),)))


class _Mesh:
    """An object's arrays in the renderer's layout, converted once."""

    def __init__(self, obj):
        self.obj_id = int(obj.obj_id)
        self.vertices = np.ascontiguousarray(obj.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(obj.faces, dtype=np.int64)
        self.colors = None if obj.colors is None else np.ascontiguousarray(obj.colors)
        self.normals = None if obj.normals is None else np.ascontiguousarray(obj.normals, dtype=np.float32)
        #: mm, radius of the bounding sphere about the model origin
        self.radius = float(np.linalg.norm(np.asarray(obj.vertices, dtype=np.float64), axis=1).max())

    def posed(self, R: np.ndarray, t: np.ndarray):
        return RenderObject(self.vertices, self.faces, R, t, colors=self.colors, normals=self.normals)


def _project(K: np.ndarray, t: np.ndarray) -> np.ndarray:
    p = K @ t
    return p[:2] / p[2]


def _shape_fill(rng: np.random.Generator, backgrounds: Backgrounds, width: int, height: int) -> np.ndarray:
    """A fill for an occluding shape: a random colour, a procedural texture or a background crop."""
    kind = int(rng.integers(3))
    if kind == 0:
        return np.broadcast_to(rng.integers(0, 256, 3, dtype=np.uint8), (height, width, 3))
    if kind == 1 or not len(backgrounds):
        return procedural_texture(rng, width, height)
    return backgrounds.sample(rng, (width, height))


def _soften_edges(image: np.ndarray, labels: np.ndarray, sigma: float = 0.7) -> np.ndarray:
    """Blurs the image on the 1-pixel band around label boundaries (hides the aliased paste edges).

    Args:
        image: (H, W, 3) uint8. labels: (H, W) integer layer of each pixel (-1 background).
    """
    edge = np.zeros(labels.shape, bool)
    edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    edge[1:, :] |= labels[1:, :] != labels[:-1, :]
    rows, cols = np.flatnonzero(edge.any(axis=1)), np.flatnonzero(edge.any(axis=0))
    if rows.size == 0:
        return image
    # Work on the edges' bounding box (plus the band and the 5x5 kernel's reach): objects are small.
    r0, r1 = max(0, rows[0] - 3), min(labels.shape[0], rows[-1] + 4)
    c0, c1 = max(0, cols[0] - 3), min(labels.shape[1], cols[-1] + 4)
    band = cv2.dilate(edge[r0:r1, c0:c1].astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    blurred = cv2.GaussianBlur(image[r0:r1, c0:c1], (5, 5), sigmaX=sigma, sigmaY=sigma)
    out = image.copy()
    out[r0:r1, c0:c1][band] = blurred[band]
    return out


def _finish(
    image: np.ndarray,
    K: np.ndarray,
    meshes: list[_Mesh],
    poses: list[tuple[np.ndarray, np.ndarray]],
    ids: np.ndarray,
    visible: list[np.ndarray],
    targets: list[int],
    occlusion: Occlusion,
    backgrounds: Backgrounds,
    rng: np.random.Generator,
) -> SynthImage:
    """Draws the occluding shapes over ``image`` and builds the annotations of every instance.

    ``ids`` (H, W) int: the instance drawn at each pixel (-1 background); ``visible`` its visible mask
    per instance (before shapes); ``targets``: indices of the instances the shapes may cover.
    """
    height, width = image.shape[:2]
    labels = ids.astype(np.int32, copy=True)
    shapes = np.zeros((height, width), bool)
    n_shapes = int(rng.integers(occlusion.shapes[0], occlusion.shapes[1] + 1)) if targets else 0
    for s in range(n_shapes):
        k = targets[int(rng.integers(len(targets)))]
        R, t = poses[k]
        r_px = float(K[0, 0]) * meshes[k].radius / float(np.linalg.norm(t))
        size = rng.uniform(*occlusion.shape_size) * 2 * r_px
        phi = rng.uniform(0, 2 * np.pi)
        offset = rng.uniform(*occlusion.shape_offset) * (r_px + 0.5 * size)
        centre = _project(K, t) + offset * np.array([np.cos(phi), np.sin(phi)])
        m = random_shape_mask(rng, width, height, centre, size)
        rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
        if rows.size:
            box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
            fill = _shape_fill(rng, backgrounds, int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1))
            image[box][m[box]] = fill[m[box]]
        labels[m] = len(meshes) + s
        shapes |= m
    image = _soften_edges(image, labels)
    full = render_masks([m.posed(R, t) for m, (R, t) in zip(meshes, poses)], K, height, width)
    instances = []
    for k, (mesh, (R, t)) in enumerate(zip(meshes, poses)):
        vis = visible[k] & full.full[k] & ~shapes
        info = gt_info_from_masks(full.full[k], vis)
        info["bbox_obj"] = full.bbox_obj[k].copy()
        info["px_count_all"] = int(full.px_count_all[k])
        info["visib_fract"] = info["px_count_visib"] / info["px_count_all"] if info["px_count_all"] else 0.0
        instances.append(SynthInstance(mesh.obj_id, R, t, full.full[k], vis, info))
    return SynthImage(image, np.asarray(K, dtype=np.float64), tuple(instances))


# Layer labels of distractors in the edge blur's map start this far above the instances'.
_DISTRACTOR_LAYERS = 10_000


class RenderedScenes:
    """Images of rendered objects on random backgrounds, with occluders (the ``render`` mode).

    Image ``index`` (a pure function of ``seed`` and ``index``, see :func:`image_rng`): a background
    (:class:`Backgrounds`); every target object once, in a pose from :func:`sample_pose` or, with
    ``source_poses``, the targets' poses in a randomly chosen source image; occluding objects and
    shapes (:class:`Occlusion`); one render of all objects with random lighting (:class:`Lighting`)
    composited over the background (exact masks from the renderer's instance map); edges softened.

    Args:
        objects: obj_id -> object model (``pymeshpose.data.objects.ObjectModel`` or anything with
            obj_id, vertices (V, 3) mm, faces (F, 3), colors (V, 3) uint8 or None, normals (V, 3) or
            None): the targets and the candidate occluders.
        targets: obj_ids rendered in every image (each once).
        K: (3, 3) intrinsics. width, height: image size in pixels.
        backgrounds: the background source (its size must be width x height).
        poses: :class:`PoseRanges` of the random target poses.
        occlusion: :class:`Occlusion`. lighting: :class:`Lighting`.
        distractors: :class:`pymeshpose.data.distractors.Distractors`: random shapes rendered with
            the objects (placed after the occluders, drawn from the same generator), never annotated.
        source_poses: None, or a sequence of source images, each a sequence of (obj_id, R (3, 3),
            t (3,) mm) of target objects (e.g. a BOP split's GT); each image then uses one of them.
        seed: the run's seed.
    """

    def __init__(
        self,
        objects,
        targets,
        K,
        width: int,
        height: int,
        backgrounds: Backgrounds,
        *,
        poses: PoseRanges = PoseRanges(),
        occlusion: Occlusion = Occlusion(),
        lighting: Lighting = Lighting(),
        distractors: Distractors = Distractors(),
        source_poses=None,
        seed: int = 0,
    ):
        self.targets = [int(o) for o in targets]
        if not self.targets:
            raise ValueError("targets: expected at least one obj_id, got none")
        if len(set(self.targets)) != len(self.targets):
            raise ValueError(f"targets: expected distinct obj_ids, got {self.targets}")
        missing = [o for o in self.targets if o not in objects]
        if missing:
            raise ValueError(f"targets: obj_ids {missing} are not among the objects given ({sorted(objects)})")
        self.meshes = {int(o): _Mesh(m) for o, m in objects.items()}
        self.occluders = [o for o in sorted(self.meshes) if o not in self.targets]
        self.K = np.asarray(K, dtype=np.float64)
        self.width, self.height = int(width), int(height)
        if (backgrounds.width, backgrounds.height) != (self.width, self.height):
            raise ValueError(
                f"backgrounds: expected size {self.width}x{self.height}, got {backgrounds.width}x{backgrounds.height}"
            )
        self.backgrounds = backgrounds
        self.poses, self.occlusion, self.lighting = poses, occlusion, lighting
        if not isinstance(distractors, Distractors):
            raise TypeError(f"distractors: expected a Distractors, got {type(distractors).__name__}")
        self.distractors = distractors
        self.source_poses = None
        if source_poses is not None:
            kept = [
                [
                    (int(o), np.asarray(R, np.float64), np.asarray(t, np.float64))
                    for o, R, t in img
                    if int(o) in self.targets
                ]
                for img in source_poses
            ]
            self.source_poses = [img for img in kept if img]
            if not self.source_poses:
                raise ValueError(f"source_poses: no source image holds any of the targets {self.targets}")
        self.seed = int(seed)

    def __call__(self, index: int) -> SynthImage:
        rng = image_rng(self.seed, index)
        image = self.backgrounds.sample(rng)
        meshes, poses = [], []
        if self.source_poses is not None:
            for obj_id, R, t in self.source_poses[int(rng.integers(len(self.source_poses)))]:
                meshes.append(self.meshes[obj_id])
                poses.append((R, t))
        else:
            for obj_id in self.targets:
                meshes.append(self.meshes[obj_id])
                poses.append(sample_pose(rng, self.K, self.width, self.height, meshes[-1].radius, self.poses))
        targets = list(range(len(meshes)))
        n_occ = min(len(self.occluders), int(rng.integers(self.occlusion.objects[0], self.occlusion.objects[1] + 1)))
        for obj_id in rng.choice(self.occluders, size=n_occ, replace=False) if n_occ else ():
            k = targets[int(rng.integers(len(targets)))]
            occ = self.meshes[int(obj_id)]
            d_t = float(np.linalg.norm(poses[k][1]))
            d = max(d_t * rng.uniform(*self.occlusion.object_distance), occ.radius + 50.0)
            reach = float(self.K[0, 0]) * (meshes[k].radius / d_t + occ.radius / d)
            phi = rng.uniform(0, 2 * np.pi)
            uv = _project(self.K, poses[k][1]) + rng.uniform(*self.occlusion.object_offset) * reach * np.array(
                [np.cos(phi), np.sin(phi)]
            )
            R_a = look_at_rotation(rng.uniform(0, 2 * np.pi), np.arcsin(rng.uniform(-1, 1)), rng.uniform(0, 2 * np.pi))
            R, t = lift_pose(
                torch.from_numpy(R_a),
                torch.from_numpy(uv),
                torch.tensor(d, dtype=torch.float64),
                torch.from_numpy(self.K),
            )
            meshes.append(occ)
            poses.append((R.numpy(), t.numpy()))
        extra = self._distractors(rng, meshes, poses, targets) if self.distractors.enabled else []
        light = self.lighting.sample(rng)
        r = render(
            [m.posed(R, t) for m, (R, t) in zip(meshes, poses)] + [m.posed(R, t) for m, R, t in extra],
            self.K,
            self.height,
            self.width,
            outputs=("rgb", "ids"),
            **light,
        )
        drawn = r.ids >= 0
        image[drawn] = r.rgb[drawn]
        visible = [r.ids == k for k in range(len(meshes))]
        ids = r.ids
        if extra:
            # distractors are background for every instance; keep their own layers for the edge blur
            ids = np.where(ids >= len(meshes), ids + _DISTRACTOR_LAYERS, ids)
        return _finish(image, self.K, meshes, poses, ids, visible, targets, self.occlusion, self.backgrounds, rng)

    def _distractors(self, rng: np.random.Generator, meshes, poses, targets) -> list:
        """Random shapes placed as :class:`pymeshpose.data.distractors.Distractors` says: (mesh, R, t)."""
        cfg = self.distractors
        out = []
        for _ in range(int(rng.integers(cfg.count[0], cfg.count[1] + 1))):
            texture = None if rng.random() < 1 / 3 else np.ascontiguousarray(_shape_fill(rng, self.backgrounds, 64, 64))
            mesh = _Mesh(distractor_mesh(rng, rng.uniform(*cfg.diameter), texture))
            if targets and rng.random() < cfg.near:
                k = targets[int(rng.integers(len(targets)))]
                d_t = float(np.linalg.norm(poses[k][1]))
                d = max(d_t * rng.uniform(*cfg.distance), mesh.radius + 50.0)
                reach = float(self.K[0, 0]) * (meshes[k].radius / d_t + mesh.radius / d)
                phi = rng.uniform(0, 2 * np.pi)
                uv = _project(self.K, poses[k][1]) + rng.uniform(*cfg.offset) * reach * np.array(
                    [np.cos(phi), np.sin(phi)]
                )
            else:
                d = max(rng.uniform(*self.poses.distance), mesh.radius + 50.0)
                uv = rng.uniform((0.0, 0.0), (self.width - 1.0, self.height - 1.0))
            R_a = look_at_rotation(rng.uniform(0, 2 * np.pi), np.arcsin(rng.uniform(-1, 1)), rng.uniform(0, 2 * np.pi))
            R, t = lift_pose(
                torch.from_numpy(R_a),
                torch.from_numpy(np.asarray(uv, np.float64)),
                torch.tensor(d, dtype=torch.float64),
                torch.from_numpy(self.K),
            )
            out.append((mesh, R.numpy(), t.numpy()))
        return out


class PastedScenes:
    """Real object instances cut out by their masks and pasted onto random backgrounds (the ``paste`` mode).

    This is the paper's training data for LINEMOD ("Cut and Paste", Dwibedi et al. 2017): the
    source is a BOP split with ``mask_visib`` (e.g. LINEMOD's real images, restricted to the
    training part of :func:`pymeshpose.data.splits.split_sequence`). Image ``index``: a source image
    (uniform among those holding a target instance with a visible mask and ``visib_fract >=
    min_visib``), a background, then every such target instance of it, farthest first, pasted by
    its visible mask:

    * ``reposition=False`` (default): at its own pixels. The pose is the source's, exactly: only the
      background changes.
    * ``reposition=True``: moved so that its centroid lands at a random pixel (drawn as in
      :func:`sample_pose`, with ``inside``), by the image of a camera rotation about its centre:
      ``R_d = R_c(uv') R_c(uv)^T`` (R_c: :func:`pymeshpose.geometry.ray_rotation`), pixels warped by
      the homography ``H = K R_d K^-1``, pose ``R' = R_d R``, ``t' = R_d t``. That is exact for a
      pinhole camera (it is what a rotated camera sees), so the pose stays valid; the distance,
      hence the scale, is kept (scaling a cut-out is not the image of any rigid motion).

    Then occluding shapes (:class:`Occlusion`; occluding objects are not pasted). The full masks
    (and bbox_obj, px_count_all) are rendered from the models in the (new) poses; a visible mask is
    the pasted mask within the full one, minus nearer pastes and shapes. Parts the source had
    occluded stay missing (they show the new background), which visib_fract reflects.

    Args:
        source: a ``pymeshpose.data.bop.BopDataset`` with mask_visib files.
        objects: obj_id -> object model, for every target.
        targets: obj_ids to paste.
        backgrounds: the background source (its size must be the source images' size).
        images: None (every source image), or the (scene_id, im_id) pairs to draw from.
        reposition: see above. inside: as :attr:`PoseRanges.inside`.
        occlusion: :class:`Occlusion` (only ``shapes``, ``shape_size``, ``shape_offset`` are used).
        min_visib: smallest visib_fract of a pasted instance (instances without scene_gt_info pass).
        seed: the run's seed.
    """

    def __init__(
        self,
        source,
        objects,
        targets,
        backgrounds: Backgrounds,
        *,
        images=None,
        reposition: bool = False,
        inside: float = 0.8,
        occlusion: Occlusion = Occlusion(objects=(0, 0)),
        min_visib: float = 0.1,
        seed: int = 0,
    ):
        self.targets = [int(o) for o in targets]
        missing = [o for o in self.targets if o not in objects]
        if not self.targets or missing:
            raise ValueError(
                f"targets: expected obj_ids among the objects given ({sorted(objects)}), got {self.targets}"
            )
        if not (0.0 <= inside <= 1.0):
            raise ValueError(f"inside: expected 0 <= inside <= 1, got {inside}")
        self.meshes = {o: _Mesh(objects[o]) for o in self.targets}
        self.source, self.backgrounds = source, backgrounds
        self.reposition, self.inside, self.occlusion, self.seed = (
            bool(reposition),
            float(inside),
            occlusion,
            int(seed),
        )
        allowed = None if images is None else {(int(s), int(i)) for s, i in images}
        self.items: list[tuple[tuple[int, int], list[int]]] = []
        for key in source.image_keys:
            if allowed is not None and key not in allowed:
                continue
            img = source.image(*key)
            chosen = [
                inst.inst_id
                for inst in img.instances
                if inst.obj_id in self.meshes
                and inst.mask_visib_path is not None
                and (inst.visib_fract is None or inst.visib_fract >= min_visib)
            ]
            if chosen:
                self.items.append((key, chosen))
        if not self.items:
            raise ValueError(
                f"source: no image of {source.split_dir} holds an instance of {self.targets} with a "
                f"mask_visib file and visib_fract >= {min_visib}"
                + ("" if allowed is None else f" among the {len(allowed)} images given")
            )

    def __call__(self, index: int) -> SynthImage:
        rng = image_rng(self.seed, index)
        key, inst_ids = self.items[int(rng.integers(len(self.items)))]
        img = self.source.image(*key)
        rgb = img.image
        height, width = rgb.shape[:2]
        image = self.backgrounds.sample(rng, (width, height))
        K = img.K
        Kt = torch.from_numpy(K)
        insts = sorted((img.instances[i] for i in inst_ids), key=lambda inst: -float(np.linalg.norm(inst.t)))
        meshes, poses, visible = [], [], []
        ids = np.full((height, width), -1, np.int32)
        for k, inst in enumerate(insts):
            mesh = self.meshes[inst.obj_id]
            R, t, pixels, mask = inst.R, inst.t, rgb, inst.mask_visib
            if self.reposition:
                margin = self.inside * float(K[0, 0]) * mesh.radius / float(np.linalg.norm(t))
                uv_new = [
                    rng.uniform(margin, n - 1 - margin) if margin < n - 1 - margin else 0.5 * (n - 1)
                    for n in (width, height)
                ]
                R_old = ray_rotation(torch.from_numpy(_project(K, t)), Kt)
                R_new = ray_rotation(torch.tensor(uv_new, dtype=torch.float64), Kt)
                R_d = (R_new @ R_old.mT).numpy()
                H = K @ R_d @ np.linalg.inv(K)
                pixels = cv2.warpPerspective(rgb, H, (width, height), flags=cv2.INTER_LINEAR)
                mask = cv2.warpPerspective(mask.astype(np.float32), H, (width, height), flags=cv2.INTER_LINEAR) >= 0.5
                R, t = R_d @ R, R_d @ t
            image[mask] = pixels[mask]
            for v in visible:
                v &= ~mask
            ids[mask] = k
            meshes.append(mesh)
            poses.append((R, t))
            visible.append(mask.copy())
        return _finish(
            image, K, meshes, poses, ids, visible, list(range(len(meshes))), self.occlusion, self.backgrounds, rng
        )


# ----------------------------------------------------------------------------------------------
# Writing a dataset: worker pool, per-image shards, resume
# ----------------------------------------------------------------------------------------------

#: images per scene folder (as BOP's PBR training sets)
IMAGES_PER_SCENE = 1000
CONFIG_NAME = "synth_config.json"
SHARDS = "shards"

_WORKER: dict = {}


def image_key(index: int) -> tuple[int, int]:
    """(scene_id, im_id) of image ``index``: scene ``index // 1000``, image ``index % 1000``."""
    return index // IMAGES_PER_SCENE, index % IMAGES_PER_SCENE


def _shard_path(split_dir: Path, index: int) -> Path:
    scene_id, im_id = image_key(index)
    return split_dir / f"{scene_id:06d}" / SHARDS / f"{im_id:06d}.json"


def _write_image(split_dir: Path, index: int, sample: SynthImage, image_ext: str, jpg_quality: int) -> None:
    """Writes image ``index``: rgb, masks, then (last) its shard, each atomically.

    The shard (``<scene>/shards/<im_id>.json``: the image's scene_gt, scene_camera and scene_gt_info
    entries) is the completion record: it exists only once every file of the image is in place.
    """
    scene_id, im_id = image_key(index)
    d = split_dir / f"{scene_id:06d}"
    save_image(d / "rgb" / f"{im_id:06d}{image_ext}", sample.rgb, jpg_quality)
    for k, inst in enumerate(sample.instances):
        save_mask(d / "mask" / f"{im_id:06d}_{k:06d}.png", inst.mask)
        save_mask(d / "mask_visib" / f"{im_id:06d}_{k:06d}.png", inst.mask_visib)
    shard = {
        "scene_id": scene_id,
        "im_id": im_id,
        "cam_K": sample.K.reshape(-1).tolist(),
        "gts": [
            {
                "obj_id": inst.obj_id,
                "cam_R_m2c": np.asarray(inst.R).reshape(-1).tolist(),
                "cam_t_m2c": np.asarray(inst.t).reshape(-1).tolist(),
            }
            for inst in sample.instances
        ],
        "gt_info": [
            {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in inst.gt_info.items()}
            for inst in sample.instances
        ],
    }
    save_json(_shard_path(split_dir, index), shard)


def _load_shard(path: Path) -> dict | None:
    try:
        shard = load_json(path)
    except (FileNotFoundError, ValueError):
        return None
    return shard if isinstance(shard, dict) and {"scene_id", "im_id", "cam_K", "gts", "gt_info"} <= set(shard) else None


def _finished(split_dir: Path) -> dict[int, dict]:
    """index -> shard of every finished image (a shard that does not parse counts as unfinished)."""
    done = {}
    for scene_dir in sorted(p for p in split_dir.glob("[0-9]" * 6) if p.is_dir()):
        for path in sorted((scene_dir / SHARDS).glob("[0-9]" * 6 + ".json")):
            shard = _load_shard(path)
            if shard is not None:
                done[int(scene_dir.name) * IMAGES_PER_SCENE + int(path.stem)] = shard
    return done


def _init_worker(generator, split_dir, image_ext, jpg_quality, threads) -> None:
    from pymeshpose._runtime import set_num_threads

    # One thread per worker process: the pool already keeps every core busy.
    if threads is not None:
        set_num_threads(threads)
        cv2.setNumThreads(threads)
    _WORKER.update(generator=generator, split_dir=Path(split_dir), image_ext=image_ext, jpg_quality=jpg_quality)


def _work(index: int) -> int:
    w = _WORKER
    _write_image(w["split_dir"], index, w["generator"](index), w["image_ext"], w["jpg_quality"])
    return index


def _merge_shards(split_dir: Path, shards: dict[int, dict]) -> None:
    """Rebuilds every scene's scene_gt / scene_camera / scene_gt_info JSON from the shards."""
    scenes: dict[int, dict[str, dict]] = {}
    for index in sorted(shards):
        s = shards[index]
        scene = scenes.setdefault(int(s["scene_id"]), {"gt": {}, "camera": {}, "info": {}})
        im_id = int(s["im_id"])
        scene["gt"][im_id] = [
            {
                "obj_id": int(g["obj_id"]),
                "cam_R_m2c": np.asarray(g["cam_R_m2c"], np.float64).reshape(3, 3),
                "cam_t_m2c": np.asarray(g["cam_t_m2c"], np.float64),
            }
            for g in s["gts"]
        ]
        scene["camera"][im_id] = {"cam_K": np.asarray(s["cam_K"], np.float64).reshape(3, 3), "depth_scale": 1.0}
        scene["info"][im_id] = [
            {k: (np.asarray(v, np.int64) if k.startswith("bbox") else v) for k, v in i.items()} for i in s["gt_info"]
        ]
    for scene_id, scene in scenes.items():
        d = split_dir / f"{scene_id:06d}"
        save_scene_gt(d / "scene_gt.json", scene["gt"])
        save_scene_camera(d / "scene_camera.json", scene["camera"])
        save_scene_gt_info(d / "scene_gt_info.json", scene["info"])


def run_generator(
    generator,
    split_dir,
    num_images: int,
    *,
    config: dict | None = None,
    workers: int = 2,
    image_ext: str = ".jpg",
    jpg_quality: int = 95,
    progress: bool = True,
) -> list[int]:
    """Makes images ``0 .. num_images - 1`` of ``generator`` into a BOP split folder, resuming.

    Images are written by a pool of ``workers`` processes, each making whole images (``workers=1``
    works in this process). Each image's files are written atomically and then its shard (the
    completion record, see :func:`_write_image`); images with a shard are skipped, so an interrupted
    run resumes where it stopped and never rewrites a finished image, and a half-written one (no
    shard) is made again. Finally the scene JSON files are rebuilt from all the shards. The image
    content depends only on the generator and the index (:func:`image_rng`), not on ``workers``.

    Args:
        generator: a callable index -> :class:`SynthImage` (:class:`RenderedScenes`,
            :class:`PastedScenes`); with ``workers > 1`` it is pickled to each worker once.
        split_dir: ``<root>/<dataset>/<split>``.
        num_images: how many images the split should hold.
        config: JSON-serialisable description of the generator; saved in ``synth_config.json`` on the
            first run and compared on a resume (a different one raises ValueError, since the images
            would then mix two settings).
        workers: number of processes, >= 1.
        image_ext: ".jpg" (BOP's PBR convention, ~10x smaller) or ".png" (lossless).
        jpg_quality: JPEG quality.
        progress: show a tqdm progress bar (on stderr).

    Returns:
        The indices made by this call (the others were already finished).
    """

    if not isinstance(num_images, (int, np.integer)) or num_images < 0:
        raise ValueError(f"num_images: expected an integer >= 0, got {num_images!r}")
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    if image_ext not in (".jpg", ".png"):
        raise ValueError(f"image_ext: expected '.jpg' or '.png', got {image_ext!r}")
    split_dir = Path(split_dir)
    split_dir.mkdir(parents=True, exist_ok=True)
    if config is not None:
        config = {**config, "image_ext": image_ext, "jpg_quality": int(jpg_quality)}
        config = json.loads(json.dumps(config))  # normalise tuples to lists, as they come back from disk
        path = split_dir / CONFIG_NAME
        if path.is_file():
            old = load_json(path)
            if old != config:
                diff = sorted(k for k in set(old) | set(config) if old.get(k) != config.get(k))
                raise ValueError(
                    f"{split_dir}: already holds images made with other settings ({', '.join(diff)} "
                    f"differ, see {path}); use another output folder or split to change them"
                )
        else:
            save_json(path, config)
    # the temporary files of atomic writes that a kill interrupted (readers skip them; they only pile up)
    for stale in split_dir.rglob(".*.tmp"):
        stale.unlink(missing_ok=True)
    done = _finished(split_dir)
    todo = [i for i in range(int(num_images)) if i not in done]
    pool = None
    if workers > 1 and len(todo) > 1:
        # Not fork: a child forked from a process whose OpenMP pool (torch's, the renderer's) has run
        # can hang in its first parallel region. The forkserver forks clean, preloaded processes; like
        # spawn, it imports the caller's __main__ (scripts need the `if __name__ == "__main__"` guard).
        if "forkserver" in mp.get_all_start_methods():
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload(["pymeshpose.data.synth"])
        else:
            ctx = mp.get_context("spawn")
        pool = ProcessPoolExecutor(
            min(workers, len(todo)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(generator, str(split_dir), image_ext, jpg_quality, 1),
        )
    bar = tqdm(
        total=int(num_images),
        initial=int(num_images) - len(todo),
        desc=f"synth {split_dir.name}",
        unit="img",
        disable=not progress or not todo,
        dynamic_ncols=True,
    )
    try:
        if pool is None:
            _init_worker(generator, split_dir, image_ext, jpg_quality, None)
            for i in todo:
                _work(i)
                bar.update()
        else:
            futures = [pool.submit(_work, i) for i in todo]
            for f in as_completed(futures):
                f.result()
                bar.update()
    except (BrokenProcessPool, BrokenPipeError) as e:
        raise RuntimeError(
            "a synthesis worker process died; a script that calls this must guard its top level "
            "with `if __name__ == '__main__':` (the workers import it), or use workers=1"
        ) from e
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        bar.close()
        _WORKER.clear()
    _merge_shards(split_dir, _finished(split_dir))
    return todo


def _copy_if_changed(src: Path, dst: Path) -> None:
    if dst.exists() and (src.resolve() == dst.resolve() or dst.stat().st_size == src.stat().st_size):
        return
    atomic_write_bytes(dst, src.read_bytes())


def synthesize(
    bop_root,
    dataset: str,
    obj_ids,
    out,
    num_images: int,
    *,
    split: str = "train_synth",
    mode: str = "render",
    backgrounds=None,
    seed: int = 0,
    workers: int = 2,
    source_split: str | None = None,
    source_images=None,
    poses: PoseRanges = PoseRanges(),
    occlusion: Occlusion = Occlusion(),
    lighting: Lighting = Lighting(),
    distractors: Distractors = Distractors(),
    occluder_ids=None,
    reposition: bool = False,
    min_visib: float = 0.1,
    image_ext: str = ".jpg",
    progress: bool = True,
) -> Path:
    """Synthesises a BOP-format training split (the Python API of ``pymeshpose synth``).

    Output layout (itself a BOP dataset; read it with ``BopDataset(out, dataset, split)``, or
    ``--bop-root OUT --dataset DATASET --split SPLIT`` on the command line)::

        OUT/DATASET/camera.json                      copied from the source dataset
        OUT/DATASET/models/, models_eval/            copied (models_info.json and the meshes)
        OUT/DATASET/SPLIT/synth_config.json          the settings (a resume must use the same)
        OUT/DATASET/SPLIT/SSSSSS/rgb/IIIIII.jpg      image index = 1000 * S + I (1000 per scene)
        OUT/DATASET/SPLIT/SSSSSS/mask/IIIIII_KKKKKK.png, mask_visib/...   per instance K
        OUT/DATASET/SPLIT/SSSSSS/scene_gt.json, scene_camera.json, scene_gt_info.json
        OUT/DATASET/SPLIT/SSSSSS/shards/IIIIII.json  per-image completion records (see run_generator)

    Modes: ``"render"`` (:class:`RenderedScenes`: rendered objects with occluders on backgrounds;
    with ``source_split``, the targets take the GT poses of that split's images) and ``"paste"``
    (:class:`PastedScenes`: cut-and-paste of the real instances of ``source_split``, which needs
    mask_visib files). The camera (K, image size) is the source dataset's camera.json (in paste
    mode, each source image's). Running again with a larger ``num_images`` (or after an
    interruption) adds the missing images only; see :func:`run_generator`.

    Args:
        bop_root: folder holding the source dataset (``bop_root/dataset``).
        dataset: dataset name, e.g. "lmo".
        obj_ids: the target objects (each appears once per image in render mode).
        out: output root (may be ``bop_root`` itself: the split is then added to the source dataset).
        num_images: number of images.
        split: output split name.
        mode: "render" or "paste".
        backgrounds: folder of background photographs, or None for procedural textures.
        seed: the run's seed; image i is a function of (seed, i) only.
        workers: worker processes (each makes whole images).
        source_split: split of the source dataset giving poses (render) or instances (paste).
        source_images: None, or (scene_id, im_id) pairs of source_split to use.
        poses, occlusion, lighting: :class:`PoseRanges`, :class:`Occlusion`, :class:`Lighting`.
        distractors: :class:`pymeshpose.data.distractors.Distractors` (render mode; the paste mode
            refuses any).
        occluder_ids: objects that may occlude (render mode); None = every non-target object of the
            dataset when ``occlusion.objects`` allows any.
        reposition: paste mode, see :class:`PastedScenes`. min_visib: paste mode, see there.
        image_ext: ".jpg" or ".png". progress: show a progress bar.

    Returns:
        The split folder ``out/dataset/split``.
    """
    from pymeshpose._runtime import __version__
    from pymeshpose.data.bop import BopDataset
    from pymeshpose.data.objects import ObjectModel

    src = Path(bop_root) / dataset
    if mode not in ("render", "paste"):
        raise ValueError(f"mode: expected 'render' or 'paste', got {mode!r}")
    if mode == "paste" and distractors.enabled:
        raise ValueError(f"distractors: the paste mode takes none, got count {distractors.count}")
    if mode == "paste" and source_split is None:
        raise ValueError("source_split: the paste mode needs a source split with mask_visib files, got None")
    camera = load_camera(src / "camera.json")
    models_dir = src / "models"
    available = sorted(load_models_info(models_dir / "models_info.json"))
    targets = [int(o) for o in obj_ids]
    unknown = [o for o in targets if o not in available]
    if not targets or unknown:
        raise ValueError(f"obj_ids: expected objects of {dataset} ({available}), got {targets}")
    if mode == "render" and occlusion.objects[1] > 0:
        occluders = (
            [o for o in available if o not in targets] if occluder_ids is None else [int(o) for o in occluder_ids]
        )
        bad = [o for o in occluders if o not in available or o in targets]
        if bad:
            raise ValueError(f"occluder_ids: expected non-target objects of {dataset}, got {bad}")
    else:
        occluders = []
    objects = {o: ObjectModel.from_bop(models_dir, o) for o in targets + occluders}
    if source_images is not None:
        source_images = sorted({(int(s), int(i)) for s, i in source_images})
    width, height = camera["width"], camera["height"]
    bg = Backgrounds(width, height, backgrounds)
    if mode == "render":
        source_poses = None
        if source_split is not None:
            ds = BopDataset(bop_root, dataset, source_split, obj_ids=targets)
            keys = ds.image_keys if source_images is None else [k for k in ds.image_keys if k in set(source_images)]
            source_poses = [[(i.obj_id, i.R, i.t) for i in ds.image(*k).instances if i.obj_id in targets] for k in keys]
        generator = RenderedScenes(
            objects,
            targets,
            camera["K"],
            width,
            height,
            bg,
            poses=poses,
            occlusion=occlusion,
            lighting=lighting,
            distractors=distractors,
            source_poses=source_poses,
            seed=seed,
        )
    else:
        ds = BopDataset(bop_root, dataset, source_split)
        generator = PastedScenes(
            ds,
            objects,
            targets,
            bg,
            images=source_images,
            reposition=reposition,
            inside=poses.inside,
            occlusion=occlusion,
            min_visib=min_visib,
            seed=seed,
        )
    out_dir = Path(out) / dataset
    _copy_if_changed(src / "camera.json", out_dir / "camera.json")
    for folder in ("models", "models_eval"):
        if (src / folder).is_dir():
            for f in sorted((src / folder).iterdir()):
                if f.is_file():
                    _copy_if_changed(f, out_dir / folder / f.name)
    config = {
        "pymeshpose": __version__,
        "mode": mode,
        "source": str(src.resolve()),
        "obj_ids": targets,
        "occluder_ids": occluders,
        "seed": int(seed),
        "backgrounds": None if backgrounds is None else [p.name for p in bg.files],
        "source_split": source_split,
        "source_images": source_images,
        "poses": asdict(poses),
        "occlusion": asdict(occlusion),
        "lighting": asdict(lighting),
        "reposition": bool(reposition),
        # only when used, so that splits made before distractors existed still resume
        **({"distractors": asdict(distractors)} if distractors.enabled and mode == "render" else {}),
        "min_visib": float(min_visib),
        "K": np.asarray(camera["K"]).reshape(-1).tolist(),
        "width": width,
        "height": height,
    }
    split_dir = out_dir / split
    run_generator(
        generator, split_dir, num_images, config=config, workers=workers, image_ext=image_ext, progress=progress
    )
    return split_dir
