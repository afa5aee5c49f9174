"""Regions of interest (ROIs): square boxes around objects, cropped and resized to the network input.

Pixel convention (OpenCV / BOP): integer coordinates are pixel centres, the pixel in row i, column j
covers [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]. A BOP box ``[x, y, w, h]`` (pixel indices x..x+w-1,
y..y+h-1) covers ``[x - 0.5, x + w - 0.5] x [y - 0.5, y + h - 0.5]``.

An ROI is a square ``(x0, y0, x1, y1)`` in those continuous image coordinates (x1 - x0 = y1 - y0 =
its side L). Cropping it to S x S pixels maps [x0, x1] onto the S output pixels' extent
[-0.5, S - 0.5]:

    u_roi = s (u - x0) - 0.5,   v_roi = s (v - y0) - 0.5,   s = S / L,

i.e. ``(u_roi, v_roi, 1) = A (u, v, 1)`` with ``A = [[s, 0, -s x0 - 0.5], [0, s, -s y0 - 0.5], [0, 0, 1]]``,
and the ROI's own intrinsics are ``K_roi = A K`` (a point projects into the crop with K_roi).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["crop_roi", "jitter_roi", "roi_matrix", "square_roi"]


def square_roi(bbox, pad: float = 1.5) -> np.ndarray:
    """Square ROI around a BOP box: same centre, side ``pad * max(w, h)``.

    Args:
        bbox: ``[x, y, w, h]`` BOP box (pixel indices), w, h >= 1.
        pad: padding factor, > 0 (1.5: the side is 1.5 times the box's longer side).

    Returns:
        (4,) float64 ``(x0, y0, x1, y1)``, image pixels (module docstring).
    """
    x, y, w, h = (float(v) for v in bbox)
    if not (w > 0 and h > 0):
        raise ValueError(f"bbox: expected w, h > 0, got {list(bbox)}")
    if not (pad > 0 and np.isfinite(pad)):
        raise ValueError(f"pad: expected a finite factor > 0, got {pad}")
    cu, cv_ = x - 0.5 + 0.5 * w, y - 0.5 + 0.5 * h
    half = 0.5 * pad * max(w, h)
    return np.array([cu - half, cv_ - half, cu + half, cv_ + half])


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
        raise ValueError(f"image: expected a (H, W) or (H, W, C) numpy array, got {getattr(image, 'shape', type(image).__name__)}")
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
        np.ascontiguousarray(window), A_window[:2], (size, size), flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0,
    )
    return out.reshape(shape)
