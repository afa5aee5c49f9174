"""The localizer's training targets: multi-scale masks and centroid heatmaps (paper eqs. 2-3).

The localizer (:mod:`pymeshpose.models.localizer`) predicts, at :data:`NUM_SCALES` scales (index
i = 0, 1, 2 for the ROI size S, S/2, S/4), a mask and a heatmap of the object's projected centroid.
The target heatmap is a 2D Gaussian of peak 1 on the centroid's projection, sigma = 5 px at scale 0
and sigma / 2^i at scale i. ROI pixel coordinates follow OpenCV/BOP (the pixel in row i, column j
has its centre at (u, v) = (j, i)); scale i samples the same ROI with pixels 2^i times larger, so a
point (u, v) at scale 0 is at ``u_i = (u + 0.5) / 2^i - 0.5``, ``v_i = (v + 0.5) / 2^i - 0.5``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from pymeshpose._checks import batched, check_tensor

__all__ = ["NUM_SCALES", "gaussian_heatmap", "localizer_targets"]

#: Scales of the localizer's outputs and targets.
NUM_SCALES = 3


def gaussian_heatmap(uv: torch.Tensor, size: int | tuple[int, int], sigma: float) -> torch.Tensor:
    """Gaussian heatmaps of peak 1: H(v, u) = exp(-((u - u0)^2 + (v - v0)^2) / (2 sigma^2)).

    Args:
        uv: (B, 2) or (2,) float, the centres (u0, v0) in pixels (pixel centres at integers).
        size: the heatmap side, or (height, width), pixels.
        sigma: the standard deviation in pixels, > 0.

    Returns:
        (B, 1, height, width) (or (1, height, width) for unbatched ``uv``), dtype and device of ``uv``.
    """
    uv, squeeze = batched(uv, 2)
    check_tensor(uv, "uv", shape=("B", 2), finite=True)
    if not sigma > 0:
        raise ValueError(f"sigma: expected > 0, got {sigma}")
    height, width = (size, size) if isinstance(size, int) else size
    if height < 1 or width < 1:
        raise ValueError(f"size: expected positive sides, got {size}")
    us = torch.arange(width, dtype=uv.dtype, device=uv.device).reshape(1, 1, width)
    vs = torch.arange(height, dtype=uv.dtype, device=uv.device).reshape(1, height, 1)
    d2 = (us - uv[:, 0, None, None]) ** 2 + (vs - uv[:, 1, None, None]) ** 2
    out = torch.exp(-d2 / (2 * sigma**2)).unsqueeze(1)
    return out[0] if squeeze else out


def localizer_targets(
    mask: torch.Tensor, uv: torch.Tensor, scales: int = NUM_SCALES, sigma: float = 5.0
) -> dict[str, list[torch.Tensor]]:
    """Multi-scale targets of the localizer from a full-resolution mask and the centroid projection.

    Scale i: the mask averaged over 2^i x 2^i blocks (the fraction of object pixels, a soft BCE
    target) and :func:`gaussian_heatmap` at (u_i, v_i) (module docstring) with sigma / 2^i.

    Args:
        mask: (B, 1, S, S) or (1, S, S), bool or float in [0, 1]; S divisible by 2^(scales - 1).
        uv: (B, 2) or (2,) float, the centroid's projection in ROI pixels at scale 0 (it may lie
            outside the ROI).
        scales: number of scales.
        sigma: the Gaussian's sigma at scale 0, pixels.

    Returns:
        dict with "masks" and "heatmaps", each a list of ``scales`` tensors (B, 1, S / 2^i, S / 2^i)
        (no batch dimension for unbatched input), in the dtype of ``uv``.
    """
    mask, squeeze = batched(mask, 4)
    uv, squeeze_uv = batched(uv, 2)
    if squeeze != squeeze_uv:
        raise ValueError(f"mask, uv: expected both batched or both unbatched, got {mask.dim()}-D and {uv.dim()}-D")
    check_tensor(uv, "uv", shape=("B", 2), finite=True)
    check_tensor(mask, "mask", shape=(uv.shape[0], 1, "S", "S"), dtypes=None)
    if not isinstance(scales, int) or scales < 1:
        raise ValueError(f"scales: expected an integer >= 1, got {scales!r}")
    side = mask.shape[-1]
    if side % (2 ** (scales - 1)):
        raise ValueError(f"mask: expected a side divisible by {2 ** (scales - 1)}, got {side}")
    m = mask.to(uv.dtype)
    masks, heatmaps = [], []
    for i in range(scales):
        f = 2**i
        masks.append(F.avg_pool2d(m, f) if f > 1 else m)
        heatmaps.append(gaussian_heatmap((uv + 0.5) / f - 0.5, side // f, sigma / f))
    if squeeze:
        masks, heatmaps = [t[0] for t in masks], [t[0] for t in heatmaps]
    return {"masks": masks, "heatmaps": heatmaps}
