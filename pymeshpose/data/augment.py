"""Online photometric augmentation of training images (applied at load time, seeded).

The paper (section 4) tweaks "the hue, saturation and exposure of the image" and adds Gaussian noise;
those are the darknet/YOLO terms, and the defaults here are the values Tekin et al.'s LINEMOD
training uses (hue 0.05, saturation 1.5, exposure 1.5). A light Gaussian blur is added (off by a
probability), which covers the defocus and motion softness real captures have and renders lack.

Every function works on one image: an ``(H, W, 3)`` float32 numpy array, RGB, intensities in [0, 1],
and returns a new array of the same kind (clipped to [0, 1]); none changes its input. Randomness
comes only from the ``np.random.Generator`` passed in, so a seed reproduces an augmentation exactly.

HSV follows OpenCV's float convention: ``V = max(R, G, B)``, ``S = (V - min(R, G, B)) / V``
(0 where V = 0), H in degrees [0, 360).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "Augment",
    "add_gaussian_noise",
    "gaussian_blur",
    "jitter_hsv",
    "random_scale",
    "scale_exposure",
    "scale_saturation",
    "shift_hue",
]


def _check_image(image, name: str = "image") -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array, got {type(image).__name__}")
    if image.dtype != np.float32:
        raise TypeError(f"{name}: expected dtype float32 (RGB in [0, 1]), got {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{name}: expected shape (H, W, 3), got {image.shape}")
    return image


def _check_range(value, name: str, low: float = 0.0) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a (low, high) pair of numbers, got {value!r}") from None
    if not (low <= lo <= hi) or not np.isfinite(hi):
        raise ValueError(f"{name}: expected {low} <= low <= high < inf, got ({lo}, {hi})")
    return lo, hi


def jitter_hsv(
    image: np.ndarray, hue_deg: float = 0.0, saturation: float = 1.0, exposure: float = 1.0
) -> np.ndarray:
    """Shifts the hue and scales the saturation and the value (exposure), in one HSV round trip.

    ``H' = (H + hue_deg) mod 360``, ``S' = min(S * saturation, 1)``, ``V' = min(V * exposure, 1)``.

    Args:
        image: (H, W, 3) float32, RGB in [0, 1].
        hue_deg: hue shift in degrees (any sign).
        saturation: saturation factor, >= 0.
        exposure: value (brightness) factor, >= 0.

    Returns:
        (H, W, 3) float32, RGB in [0, 1].
    """
    _check_image(image)
    if not (saturation >= 0 and exposure >= 0 and np.isfinite(saturation) and np.isfinite(exposure)):
        raise ValueError(f"saturation, exposure: expected finite factors >= 0, got {saturation}, {exposure}")
    if not np.isfinite(hue_deg):
        raise ValueError(f"hue_deg: expected a finite angle, got {hue_deg}")
    if image.size == 0:
        return image.copy()
    hsv = cv2.cvtColor(np.clip(image, 0.0, 1.0), cv2.COLOR_RGB2HSV)
    if hue_deg:
        hsv[..., 0] = np.mod(hsv[..., 0] + np.float32(hue_deg), 360.0)
    if saturation != 1.0:
        hsv[..., 1] = np.minimum(hsv[..., 1] * np.float32(saturation), 1.0)
    if exposure != 1.0:
        hsv[..., 2] = np.minimum(hsv[..., 2] * np.float32(exposure), 1.0)
    return np.clip(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), 0.0, 1.0)


def shift_hue(image: np.ndarray, degrees: float) -> np.ndarray:
    """Rotates every pixel's hue by ``degrees``; saturation and value are unchanged. See :func:`jitter_hsv`."""
    return jitter_hsv(image, hue_deg=degrees)


def scale_saturation(image: np.ndarray, factor: float) -> np.ndarray:
    """Multiplies every pixel's saturation by ``factor`` (clipped to 1). See :func:`jitter_hsv`."""
    return jitter_hsv(image, saturation=factor)


def scale_exposure(image: np.ndarray, factor: float) -> np.ndarray:
    """Multiplies every pixel's value, max(R, G, B), by ``factor`` (clipped to 1). See :func:`jitter_hsv`."""
    return jitter_hsv(image, exposure=factor)


def add_gaussian_noise(image: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """Adds i.i.d. zero-mean Gaussian noise of standard deviation ``std`` to every pixel and channel.

    Args:
        image: (H, W, 3) float32, RGB in [0, 1].
        std: standard deviation in intensity units ([0, 1] scale; 0.01 is 2.55 grey levels), >= 0.
        rng: the random generator.

    Returns:
        (H, W, 3) float32, clipped to [0, 1] (the clipping lowers the measured std near 0 and 1).
    """
    _check_image(image)
    if not (std >= 0 and np.isfinite(std)):
        raise ValueError(f"std: expected a finite value >= 0, got {std}")
    if std == 0 or image.size == 0:
        return image.copy()
    noise = rng.standard_normal(image.shape, dtype=np.float32) * np.float32(std)
    return np.clip(image + noise, 0.0, 1.0)


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Blurs with an isotropic Gaussian of standard deviation ``sigma`` pixels (kernel 2*ceil(3 sigma)+1).

    Borders are reflected (OpenCV's BORDER_REFLECT_101). ``sigma`` = 0 returns a copy.
    """
    _check_image(image)
    if not (sigma >= 0 and np.isfinite(sigma)):
        raise ValueError(f"sigma: expected a finite value >= 0, got {sigma}")
    if sigma == 0 or image.size == 0:
        return image.copy()
    k = 2 * int(np.ceil(3 * sigma)) + 1
    return cv2.GaussianBlur(image, (k, k), sigmaX=float(sigma), sigmaY=float(sigma))


def random_scale(rng: np.random.Generator, limit: float) -> float:
    """darknet's ``rand_scale``: ``u ~ U[1, limit]``, then ``u`` or ``1/u`` with probability 1/2 each."""
    if not (limit >= 1 and np.isfinite(limit)):
        raise ValueError(f"limit: expected a finite value >= 1, got {limit}")
    u = rng.uniform(1.0, limit)
    return float(u if rng.random() < 0.5 else 1.0 / u)


@dataclass(frozen=True)
class Augment:
    """Random photometric augmentation; ``augment(image, rng)`` applies it.

    In order: HSV jitter (always), then blur (with probability ``blur_prob``), then Gaussian noise
    (with probability ``noise_prob``), then clipping to [0, 1].

    Attributes:
        hue: hue shift ``delta ~ U[-hue, hue]`` in turns (fractions of the colour circle; 0.05 =
            +-18 degrees), 0 <= hue <= 0.5.
        saturation: saturation factor drawn by :func:`random_scale` (in [1/saturation, saturation]), >= 1.
        exposure: value factor drawn by :func:`random_scale` (in [1/exposure, exposure]), >= 1.
        noise_std: (low, high) range of the noise standard deviation (uniform), [0, 1] intensity units.
        noise_prob: probability of adding noise.
        blur_sigma: (low, high) range of the blur sigma in pixels (uniform).
        blur_prob: probability of blurring.
    """

    hue: float = 0.05
    saturation: float = 1.5
    exposure: float = 1.5
    noise_std: tuple[float, float] = (0.0, 0.03)
    noise_prob: float = 0.5
    blur_sigma: tuple[float, float] = (0.3, 1.0)
    blur_prob: float = 0.25

    def __post_init__(self):
        if not (0.0 <= self.hue <= 0.5):
            raise ValueError(f"hue: expected 0 <= hue <= 0.5 (turns), got {self.hue}")
        for name in ("saturation", "exposure"):
            v = getattr(self, name)
            if not (v >= 1.0 and np.isfinite(v)):
                raise ValueError(f"{name}: expected a finite factor >= 1, got {v}")
        for name in ("noise_prob", "blur_prob"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"{name}: expected a probability in [0, 1], got {v}")
        object.__setattr__(self, "noise_std", _check_range(self.noise_std, "noise_std"))
        object.__setattr__(self, "blur_sigma", _check_range(self.blur_sigma, "blur_sigma"))

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Augments one image.

        Args:
            image: (H, W, 3) float32, RGB in [0, 1].
            rng: the random generator (the only source of randomness).

        Returns:
            (H, W, 3) float32, RGB in [0, 1]; a new array.
        """
        _check_image(image)
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        # Draw every random number up front, in a fixed order, so one seed gives one augmentation
        # whatever the probabilities select.
        hue_deg = rng.uniform(-self.hue, self.hue) * 360.0
        sat = random_scale(rng, self.saturation)
        exp = random_scale(rng, self.exposure)
        do_blur = rng.random() < self.blur_prob
        sigma = rng.uniform(*self.blur_sigma)
        do_noise = rng.random() < self.noise_prob
        std = rng.uniform(*self.noise_std)
        out = jitter_hsv(image, hue_deg, sat, exp)
        if do_blur and sigma > 0:
            out = gaussian_blur(out, sigma)
        if do_noise and std > 0:
            out = add_gaussian_noise(out, std, rng)
        return out
