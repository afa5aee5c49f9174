"""Backgrounds of synthetic images (crops of photographs, procedural textures) and random 2D shapes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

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
