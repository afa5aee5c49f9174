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

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """One random background, (height, width, 3) uint8 RGB."""
        if not self.files:
            return procedural_texture(rng, self.width, self.height)
        img = self._load(int(rng.integers(len(self.files))))
        h, w = img.shape[:2]
        aspect = self.width / self.height
        cw_max, ch_max = (w, w / aspect) if w / h < aspect else (h * aspect, h)
        s = rng.uniform(0.5, 1.0)
        cw, ch = max(1, int(cw_max * s)), max(1, int(ch_max * s))
        x0 = int(rng.integers(0, w - cw + 1))
        y0 = int(rng.integers(0, h - ch + 1))
        crop = img[y0 : y0 + ch, x0 : x0 + cw]
        interp = cv2.INTER_AREA if cw > self.width else cv2.INTER_LINEAR
        out = cv2.resize(crop, (self.width, self.height), interpolation=interp)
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
