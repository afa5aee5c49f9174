"""Synthetic training data: random poses, backgrounds, textures and occluding shapes.

Images here are (H, W, 3) uint8 RGB numpy arrays (OpenCV's BGR only at file boundaries), masks are
(H, W) bool. Every random draw comes from the ``np.random.Generator`` passed in.

Random poses (:class:`PoseRanges`, :func:`sample_pose`) are built allocentrically: a virtual camera
on a sphere around the object looks at its model-frame origin (the centroid: BOP models are centred
near it), with the model's +z axis up in the image, then rolls about its optical axis; the object
is then moved to a random pixel along its ray, ``R = R_c R_a``, ``t = d r``
(:func:`pymeshpose.geometry.lift_pose`), which keeps its distance and its appearance from the
centroid's ray.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from pymeshpose.geometry import lift_pose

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
        s = 0.5 + 0.5 * np.sin(_rotated_coords(rng, width, height) * np.float32(2 * np.pi / period) + rng.uniform(0, 2 * np.pi))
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
    in a per-process cache, reduced (INTER_AREA) to at most twice the output size, so huge
    photographs cost one decode. Without photographs, :func:`procedural_texture`.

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


def _check_pair(value, name: str, low: float = -np.inf, high: float = np.inf) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a (low, high) pair of numbers, got {value!r}") from None
    if not (low <= lo <= hi <= high):
        raise ValueError(f"{name}: expected {low} <= low <= high <= {high}, got ({lo}, {hi})")
    return lo, hi


@dataclass(frozen=True)
class PoseRanges:
    """Ranges of the random poses (uniform in each range). Defaults suit LM-O (LINEMOD objects on a table).

    The viewpoint: the camera sits at ``d (cos e cos a, cos e sin a, sin e)`` in the model frame
    (azimuth a about the model's z axis from its x axis, elevation e above its xy plane), looks at
    the origin with the model's +z axis pointing up in the image, and rolls by the in-plane angle
    (a positive angle turns the image content clockwise on screen, i.e. counter-clockwise about the
    optical axis +z: ``R_a = Rz(inplane) R_lookat``). The LM-O test poses have distances 470-1480 mm
    (5-95%: 700-1300), elevations 1-86 degrees (5-95%: 12-71), in-plane angles 5-95%: -53 to 33
    degrees.

    Attributes:
        distance: (min, max) |t| in mm, the camera-centre to model-origin distance (600-1200 mm).
        azimuth_deg: (min, max) azimuth in degrees (full circle).
        elevation_deg: (min, max) elevation in degrees, within [-90, 90] (0-85: the upper hemisphere).
        inplane_deg: (min, max) in-plane rotation in degrees (-60 to 60).
        inside: how much of the object stays in the image: the projected centroid is drawn
            uniformly among pixels at least ``inside * r_px`` from the image border, with
            ``r_px = fx * radius / d`` the projected radius of the model's bounding sphere about
            its origin; 1 keeps that circle inside (the whole object), 0 lets the centroid reach
            the border. In [0, 1]; default 0.8 ("mostly inside").
    """

    distance: tuple[float, float] = (600.0, 1200.0)
    azimuth_deg: tuple[float, float] = (0.0, 360.0)
    elevation_deg: tuple[float, float] = (0.0, 85.0)
    inplane_deg: tuple[float, float] = (-60.0, 60.0)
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
    rng: np.random.Generator, K: np.ndarray, width: int, height: int, radius: float, ranges: PoseRanges = PoseRanges()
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

    Each occluder picks a target (uniformly) and sits in front of it: its centroid projects at
    ``uv_target + o * r_px * (cos phi, sin phi)`` (phi uniform, o drawn from the offset range, r_px
    the target's projected bounding radius), so it covers part of the target. Occluding objects are
    other objects of the dataset (each at most once per image, never a target), uniformly rotated,
    at ``f * d_target`` (f from ``object_distance``; at least their radius + 50 mm from the camera);
    they are annotated like any other instance. Shapes (:func:`random_shape_mask`, filled with a
    random colour, a procedural texture or a crop of a background photograph) are drawn on top of
    everything, are not annotated, and are removed from every visible mask.

    Attributes:
        objects: (min, max) number of occluding objects per image (uniform integer; capped by the
            number of non-target objects of the dataset).
        object_distance: (min, max) of f, the occluder's distance over its target's.
        object_offset: (min, max) of o for occluding objects.
        shapes: (min, max) number of random 2D shapes per image.
        shape_size: (min, max) shape diameter in units of the target's projected diameter 2 r_px.
        shape_offset: (min, max) of o for shapes.
    """

    objects: tuple[int, int] = (0, 2)
    object_distance: tuple[float, float] = (0.45, 0.8)
    object_offset: tuple[float, float] = (0.4, 1.2)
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

    Per image: ambient and diffuse uniform in their ranges; the direction towards the light makes an
    angle ``theta ~ U[0, cone_deg]`` with the direction back to the camera (0, 0, -1), at a uniform
    azimuth about it.

    Attributes:
        ambient: (min, max) ambient weight, >= 0.
        diffuse: (min, max) diffuse weight, >= 0.
        cone_deg: largest angle between the light and the camera direction, in [0, 90] degrees.
    """

    ambient: tuple[float, float] = (0.2, 0.5)
    diffuse: tuple[float, float] = (0.5, 0.9)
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
        from pymeshpose.render import RenderObject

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
    if not edge.any():
        return image
    band = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    blurred = cv2.GaussianBlur(image, (5, 5), sigmaX=sigma, sigmaY=sigma)
    out = image.copy()
    out[band] = blurred[band]
    return out


def _finish(
    image: np.ndarray, K: np.ndarray, meshes: list[_Mesh], poses: list[tuple[np.ndarray, np.ndarray]],
    ids: np.ndarray, visible: list[np.ndarray], targets: list[int], occlusion: Occlusion,
    backgrounds: Backgrounds, rng: np.random.Generator,
) -> SynthImage:
    """Draws the occluding shapes over ``image`` and builds the annotations of every instance.

    ``ids`` (H, W) int: the instance drawn at each pixel (-1 background); ``visible`` its visible mask
    per instance (before shapes); ``targets``: indices of the instances the shapes may cover.
    """
    from pymeshpose.data.bop import gt_info_from_masks
    from pymeshpose.render import render_masks

    height, width = image.shape[:2]
    labels = ids.astype(np.int32, copy=True)
    shapes = np.zeros((height, width), bool)
    n_shapes = int(rng.integers(occlusion.shapes[0], occlusion.shapes[1] + 1)) if targets else 0
    for s in range(n_shapes):
        k = targets[int(rng.integers(len(targets)))]
        R, t = poses[k]
        r_px = float(K[0, 0]) * meshes[k].radius / float(np.linalg.norm(t))
        phi = rng.uniform(0, 2 * np.pi)
        centre = _project(K, t) + rng.uniform(*occlusion.shape_offset) * r_px * np.array([np.cos(phi), np.sin(phi)])
        m = random_shape_mask(rng, width, height, centre, rng.uniform(*occlusion.shape_size) * 2 * r_px)
        fill = _shape_fill(rng, backgrounds, width, height)
        image[m] = fill[m]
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
        source_poses: None, or a sequence of source images, each a sequence of (obj_id, R (3, 3),
            t (3,) mm) of target objects (e.g. a BOP split's GT); each image then uses one of them.
        seed: the run's seed.
    """

    def __init__(self, objects, targets, K, width: int, height: int, backgrounds: Backgrounds, *,
                 poses: PoseRanges = PoseRanges(), occlusion: Occlusion = Occlusion(), lighting: Lighting = Lighting(),
                 source_poses=None, seed: int = 0):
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
            raise ValueError(f"backgrounds: expected size {self.width}x{self.height}, got "
                             f"{backgrounds.width}x{backgrounds.height}")
        self.backgrounds = backgrounds
        self.poses, self.occlusion, self.lighting = poses, occlusion, lighting
        self.source_poses = None
        if source_poses is not None:
            kept = [[(int(o), np.asarray(R, np.float64), np.asarray(t, np.float64)) for o, R, t in img if int(o) in self.targets]
                    for img in source_poses]
            self.source_poses = [img for img in kept if img]
            if not self.source_poses:
                raise ValueError(f"source_poses: no source image holds any of the targets {self.targets}")
        self.seed = int(seed)

    def __call__(self, index: int) -> SynthImage:
        from pymeshpose.render import render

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
            R_t, t_t = poses[k]
            d_t = float(np.linalg.norm(t_t))
            r_px = float(self.K[0, 0]) * meshes[k].radius / d_t
            phi = rng.uniform(0, 2 * np.pi)
            uv = _project(self.K, t_t) + rng.uniform(*self.occlusion.object_offset) * r_px * np.array([np.cos(phi), np.sin(phi)])
            d = max(d_t * rng.uniform(*self.occlusion.object_distance), occ.radius + 50.0)
            R_a = look_at_rotation(rng.uniform(0, 2 * np.pi), np.arcsin(rng.uniform(-1, 1)), rng.uniform(0, 2 * np.pi))
            R, t = lift_pose(torch.from_numpy(R_a), torch.from_numpy(uv), torch.tensor(d, dtype=torch.float64),
                             torch.from_numpy(self.K))
            meshes.append(occ)
            poses.append((R.numpy(), t.numpy()))
        light = self.lighting.sample(rng)
        r = render([m.posed(R, t) for m, (R, t) in zip(meshes, poses)], self.K, self.height, self.width,
                   outputs=("rgb", "ids"), **light)
        drawn = r.ids >= 0
        image[drawn] = r.rgb[drawn]
        visible = [r.ids == k for k in range(len(meshes))]
        return _finish(image, self.K, meshes, poses, r.ids, visible, targets, self.occlusion, self.backgrounds, rng)
