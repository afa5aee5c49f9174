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
    "StrongAugment",
    "make_augment",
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


def _check_call(image, rng) -> None:
    """The arguments of an augmentation's ``__call__``: an image as :func:`_check_image` wants it and a generator."""
    _check_image(image)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")


def _check_range(value, name: str, low: float = 0.0) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a (low, high) pair of numbers, got {value!r}") from None
    if not (low <= lo <= hi) or not np.isfinite(hi):
        raise ValueError(f"{name}: expected {low} <= low <= high < inf, got ({lo}, {hi})")
    return lo, hi


def jitter_hsv(image: np.ndarray, hue_deg: float = 0.0, saturation: float = 1.0, exposure: float = 1.0) -> np.ndarray:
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
        _check_call(image, rng)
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


def _albumentations():
    """albumentations, imported on first use (it is heavy) and kept from checking online for updates."""
    import os

    os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
    import albumentations

    return albumentations


_LUMA = np.array([0.299, 0.587, 0.114], np.float32)


def _grey(image: np.ndarray) -> np.ndarray:
    return (image @ _LUMA)[..., None]


def _blend(image: np.ndarray, other, alpha: float) -> np.ndarray:
    """``other + alpha (image - other)``: alpha 0 gives ``other``, 1 the image, > 1 extrapolates."""
    return other + np.float32(alpha) * (image - other)


# Per-pixel operations of StrongAugment, written here: each is one line of arithmetic, where
# albumentations' per-call validation costs ~0.5-2.5 ms on a 128x128 crop.
_POINT_OPS = {
    "contrast": lambda x, r: _blend(x, _grey(x).mean(), r.uniform(0.2, 3.0)),
    "brightness": lambda x, r: x * np.float32(r.uniform(0.3, 2.0)),
    "colour": lambda x, r: _blend(x, _grey(x), r.uniform(0.0, 3.0)),
    "shift": lambda x, r: x + r.uniform(-25 / 255, 25 / 255, size=3).astype(np.float32),
    "invert": lambda x, r: np.where(r.random(3) < 0.2, 1.0 - x, x).astype(np.float32),
    "multiply_channels": lambda x, r: x * r.uniform(0.6, 1.4, size=3).astype(np.float32),
    "multiply": lambda x, r: x * np.float32(r.uniform(0.6, 1.4)),
    "linear_contrast": lambda x, r: _blend(x, x.mean(axis=(0, 1), keepdims=True), r.uniform(0.5, 2.2)),
    "grey": lambda x, r: _blend(x, _grey(x), 1.0 - r.uniform(0.0, 1.0)),
}


@dataclass(frozen=True)
class StrongAugment:
    """Sim-to-real photometric augmentation: the GDR-Net / CosyPose recipe; ``augment(image, rng)``.

    With probability ``prob`` (0.8) the image goes through these operations in a random order, each
    applied with its own probability (the recipe's); otherwise it is returned unchanged (a copy):

    ==========================================  =====  ==========================================
    operation                                     p     parameters
    ==========================================  =====  ==========================================
    coarse dropout (black rectangles)            0.5    1-6 holes, sides 5-15% of the image's
    Gaussian blur                                0.4    sigma 0.1-3 px
    sharpening                                   0.3    alpha 0-1
    contrast                                     0.3    factor 0.2-3
    brightness                                   0.5    factor 0.3-2
    colour (saturation; 0 = greyscale)           0.3    factor 0-3
    additive shift, per channel                  0.5    -25..25 grey levels
    inversion of each channel                    0.3    each channel with probability 0.2
    multiply, per channel                        0.5    0.6-1.4
    multiply, all channels                       0.5    0.6-1.4
    Gaussian noise                               0.3    std 2-15 grey levels
    linear contrast about the mean               0.5    0.5-2.2
    greyscale blend                              0.5    alpha 0-1
    ==========================================  =====  ==========================================

    The recipe's brightness, contrast and colour factors (up to 6, 50 and 20, in PIL's units on
    uint8 images) are narrowed here to the range where an image still shows its object; the rest
    follow it. Dropout, blur, sharpening and noise are albumentations' (a maintained library, its
    ops tested on float images); the per-pixel arithmetic is written here (albumentations' per-call
    overhead is 10-50x the arithmetic on a 128x128 crop). Randomness: every draw
    comes from ``rng`` (it seeds albumentations' generators per call), so one seed gives one
    augmentation.

    Attributes:
        prob: probability of augmenting an image at all, in [0, 1].
    """

    prob: float = 0.8

    def __post_init__(self):
        if not (0.0 <= self.prob <= 1.0):
            raise ValueError(f"prob: expected a probability in [0, 1], got {self.prob}")
        A = _albumentations()
        ops = [
            (
                0.5,
                A.CoarseDropout(
                    num_holes_range=(1, 6), hole_height_range=(0.05, 0.15), hole_width_range=(0.05, 0.15), fill=0, p=1.0
                ),
            ),
            (0.4, A.GaussianBlur(sigma_limit=(0.1, 3.0), p=1.0)),
            (0.3, A.Sharpen(alpha=(0.0, 1.0), lightness=(1.0, 1.0), p=1.0)),
            (0.3, "contrast"),
            (0.5, "brightness"),
            (0.3, "colour"),
            (0.5, "shift"),
            (0.3, "invert"),
            (0.5, "multiply_channels"),
            (0.5, "multiply"),
            (0.3, A.GaussNoise(std_range=(2 / 255, 15 / 255), p=1.0)),
            (0.5, "linear_contrast"),
            (0.5, "grey"),
        ]
        object.__setattr__(self, "_ops", tuple(ops))

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Augments one image.

        Args:
            image: (H, W, 3) float32, RGB in [0, 1].
            rng: the random generator (the only source of randomness).

        Returns:
            (H, W, 3) float32, RGB in [0, 1]; a new array.
        """
        _check_call(image, rng)
        out = np.array(image, dtype=np.float32, copy=True)
        # Every draw up front, in a fixed order, so one seed gives one augmentation.
        active = rng.random() < self.prob
        order = rng.permutation(len(self._ops))
        draws = rng.random(len(self._ops))
        seeds = rng.integers(0, 2**31 - 1, size=len(self._ops))
        if not active or out.size == 0:
            return out
        for i in order:
            p, op = self._ops[i]
            if draws[i] >= p:
                continue
            if isinstance(op, str):
                out = _POINT_OPS[op](out, np.random.default_rng(int(seeds[i])))
            else:
                op.set_random_seed(int(seeds[i]))
                out = op(image=out)["image"]
            out = np.clip(out, 0.0, 1.0).astype(np.float32, copy=False)
        return np.ascontiguousarray(out)


#: The photometric recipes :func:`make_augment` builds, by name.
AUGMENT_RECIPES = ("basic", "strong")


def make_augment(recipe: str):
    """The training augmentation of a recipe name: ``"basic"`` (:class:`Augment`: the paper's HSV
    jitter, blur and noise) or ``"strong"`` (:class:`StrongAugment`: the sim-to-real recipe)."""
    if recipe == "basic":
        return Augment()
    if recipe == "strong":
        return StrongAugment()
    raise ValueError(f"augment_recipe: expected one of {', '.join(AUGMENT_RECIPES)}, got {recipe!r}")
