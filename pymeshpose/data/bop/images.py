"""BOP images: colour, masks and depth, read and written atomically."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from pymeshpose._io import atomic_write_bytes
from pymeshpose.data.bop._validate import (
    _RGB_EXTS,
)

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
