"""From the network's ROI outputs to a 6D pose (paper section 3.3), for training validation and inference.

Everything happens in the ROI's own camera ``K_roi = A K`` (A: image pixels -> ROI pixels, see
:mod:`pymeshpose.data.crops`): a ray through an ROI pixel under K_roi is the ray through the
corresponding image pixel under K, so the centroid and the mask box are used in ROI pixels as the
network predicts them.

Distance (SSD-6D, as in the paper): the object, turned by its predicted allocentric rotation and
placed at a reference distance d on the centroid's ray, projects to a box of diagonal l; the
predicted mask's box has diagonal l^, so

    d^ = l d / l^,      R = R_c R_a,      t = d^ r

with r the centroid's unit ray and R_c the rotation of the optical axis onto it
(:func:`pymeshpose.geometry.lift_pose`). The model's projected box is that of its vertices (the
silhouette of a mesh reaches its box at vertices, so this is the rendered box without a render).

l is not exactly proportional to 1 / d (perspective: a near object's depth extent changes its box
more), so one step from a far reference distance is off by a few percent for near objects. The
fixed-point iteration ``d_{k+1} = d_k l(d_k) / l^`` from d_0 = d removes that: after it, the model
placed at d^ projects to a box of diagonal l^ (to ~1e-4 relative after 3 steps).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from pymeshpose import _core
from pymeshpose._checks import FLOAT_DTYPES, check_tensor
from pymeshpose.geometry.camera import lift_pose, project
from pymeshpose.geometry.rotations import orthonormalize

#: Mask components smaller than this fraction of the largest are speckle: left out of a predicted
#: mask's box by :meth:`pymeshpose.PoseEstimator.predict` and by training validation.
MASK_MIN_FRACTION = 0.2


def mask_box_diagonal(mask: torch.Tensor, threshold: float = 0.5, min_fraction: float = 0.0) -> torch.Tensor:
    """Diagonal of the bounding box of each mask's pixels above ``threshold``, in pixels.

    A box spanning columns j0..j1 and rows i0..i1 (pixel centres) covers
    [j0 - 0.5, j1 + 0.5] x [i0 - 0.5, i1 + 0.5]: its diagonal is
    sqrt((j1 - j0 + 1)^2 + (i1 - i0 + 1)^2). An empty mask has diagonal 0.

    With ``min_fraction > 0`` speckle is left out first: of the 8-connected components of
    ``mask > threshold``, those smaller than ``min_fraction`` times the largest do not count (an
    object cut in two by an occluder keeps both parts); :func:`drop_speckle` is the same on arrays.

    Args:
        mask: (B, H, W) or (B, 1, H, W) float, mask probabilities (or any score).
        threshold: pixels with ``mask > threshold`` belong to the object.
        min_fraction: in [0, 1]; 0 keeps every pixel.

    Returns:
        (B,) float, same dtype and device as ``mask`` (not differentiable). CPU tensors run the C++
        kernel (cpp/geometry/lifting.cpp: a union-find labelling when min_fraction > 0), others the
        same computation in PyTorch (the speckle removal, if asked for, on the host with OpenCV).
    """
    check_tensor(mask, "mask")
    if mask.dim() == 4 and mask.shape[1] == 1:
        mask = mask[:, 0]
    if mask.dim() != 3:
        raise ValueError(f"mask: expected shape (B, H, W) or (B, 1, H, W), got {tuple(mask.shape)}")
    min_fraction = _check_fraction(min_fraction)
    if mask.device.type == "cpu":
        out = torch.empty(mask.shape[0], dtype=mask.dtype)
        _core.mask_box_diagonal(mask.detach().contiguous().numpy(), float(threshold), out.numpy(), min_fraction)
        return out
    if min_fraction > 0:
        mask = torch.from_numpy(drop_speckle(mask.detach().cpu().numpy(), threshold, min_fraction)).to(mask.device)
    return _mask_box_diagonal_torch(mask, threshold)


def _check_fraction(min_fraction) -> float:
    if not (isinstance(min_fraction, (int, float)) and 0.0 <= min_fraction <= 1.0):
        raise ValueError(f"min_fraction: expected a fraction in [0, 1], got {min_fraction!r}")
    return float(min_fraction)


def drop_speckle(masks: np.ndarray, threshold: float = 0.5, min_fraction: float = MASK_MIN_FRACTION) -> np.ndarray:
    """Masks without their speckle: of the 8-connected components of ``mask > threshold``, those
    smaller than ``min_fraction`` times the largest are set to 0; the other pixels keep their values.

    Args:
        masks: (B, H, W) float mask probabilities.
        threshold: the object's probability threshold.
        min_fraction: in [0, 1].

    Returns:
        (B, H, W) array of the input's dtype (a copy).
    """
    import cv2

    min_fraction = _check_fraction(min_fraction)
    out = np.array(masks, copy=True)
    for k in range(out.shape[0]):
        n, labels, stats, _ = cv2.connectedComponentsWithStats((out[k] > threshold).astype(np.uint8), connectivity=8)
        if n <= 2:
            continue
        area = stats[1:, cv2.CC_STAT_AREA]
        small = np.flatnonzero(area < min_fraction * area.max()) + 1
        out[k][np.isin(labels, small)] = 0
    return out


def _mask_box_diagonal_torch(mask: torch.Tensor, threshold: float) -> torch.Tensor:
    """The PyTorch path of :func:`mask_box_diagonal` on (B, H, W) masks (any device)."""
    on = mask > threshold
    if on.shape[1] == 0 or on.shape[2] == 0:  # no pixels (amin/amax below have nothing to reduce)
        return torch.zeros(on.shape[0], dtype=mask.dtype, device=mask.device)
    rows, cols = on.any(2), on.any(1)

    def extent(hit: torch.Tensor) -> torch.Tensor:
        idx = torch.arange(hit.shape[1], device=hit.device, dtype=mask.dtype).expand_as(hit)
        lo = torch.where(hit, idx, torch.full_like(idx, float("inf"))).amin(1)
        hi = torch.where(hit, idx, torch.full_like(idx, -float("inf"))).amax(1)
        return torch.where(hit.any(1), hi - lo + 1, torch.zeros_like(lo))

    return torch.hypot(extent(cols), extent(rows))


def projected_box_diagonal(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Diagonal (pixels) of the box of the model's points projected with pose (R, t) and intrinsics K.

    Args:
        points: (N, 3) float, model frame, mm.
        R: (B, 3, 3), t: (B, 3) mm, K: (3, 3) or (B, 3, 3); x_cam = R @ x_model + t.

    Returns:
        (B,) float, pixels.
    """
    uv = project(points, K, R, t)
    extent = uv.amax(-2) - uv.amin(-2)
    return extent.norm(dim=-1)


def lift_from_mask_box(
    R_allo: torch.Tensor,
    uv: torch.Tensor,
    box_diagonal: torch.Tensor,
    K: torch.Tensor,
    points: torch.Tensor,
    reference_distance: float = 1000.0,
    iterations: int = 3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """6D pose from the allocentric rotation, the centroid pixel and the mask box's diagonal.

    ``d^ = l d / l^`` (module docstring), ``R = R_c R_a``, ``t = d^ r``.

    Args:
        R_allo: (B, 3, 3) float, allocentric rotation R_a.
        uv: (B, 2), the centroid's pixel under K (integer coordinates are pixel centres).
        box_diagonal: (B,) > 0, diagonal l^ of the object's box in pixels of the same image as uv
            (clamped below at 1 pixel, so an empty mask gives a far, finite pose).
        K: (3, 3) or (B, 3, 3) pinhole intrinsics of that image (e.g. the ROI's K_roi).
        points: (N, 3) model points (mm, model frame), e.g. the mesh vertices.
        reference_distance: d, mm, where the model is placed to measure l.
        iterations: number of steps d_{k+1} = d_k l(d_k) / l^ (1: the paper's single step).
        All tensors the same dtype and device.

    Returns:
        R: (B, 3, 3) and t: (B, 3) mm, camera frame; x_cam = R @ x_model + t.

    Without a gradient to compute, CPU tensors of one dtype with these batched shapes run one C++
    kernel (cpp/geometry/lifting.cpp, in double); otherwise differentiable PyTorch ops.
    """
    check_tensor(box_diagonal, "box_diagonal", shape=("B",))
    check_tensor(points, "points", shape=("N", 3))
    if points.shape[0] == 0:
        raise ValueError("points: expected at least one model point, got shape (0, 3)")
    if not (isinstance(iterations, int) and iterations >= 1):
        raise ValueError(f"iterations: expected an integer >= 1, got {iterations!r}")
    if not (reference_distance > 0 and math.isfinite(reference_distance)):
        raise ValueError(f"reference_distance: expected a distance > 0 (mm), finite, got {reference_distance!r}")
    if _core_lift_applies(R_allo, uv, box_diagonal, K, points):
        b = R_allo.shape[0]
        R, t = torch.empty(b, 3, 3, dtype=R_allo.dtype), torch.empty(b, 3, dtype=R_allo.dtype)
        k = K.reshape(-1, 3, 3)
        _core.lift_mask_box(
            *(x.detach().contiguous().numpy() for x in (R_allo, uv, box_diagonal, k, points)),
            float(reference_distance),
            iterations,
            R.numpy(),
            t.numpy(),
        )
        return R, t
    return _lift_from_mask_box_torch(R_allo, uv, box_diagonal, K, points, reference_distance, iterations)


def _core_lift_applies(R_allo, uv, box_diagonal, K, points) -> bool:
    """Whether :func:`lift_from_mask_box` can run the C++ kernel: CPU tensors of one float dtype,
    the batched shapes, at least one point, and no gradient needed. Anything else takes the PyTorch
    path, which raises the documented errors."""
    args = (R_allo, uv, box_diagonal, K, points)
    if not all(isinstance(x, torch.Tensor) and x.device.type == "cpu" and x.dtype == R_allo.dtype for x in args):
        return False
    if R_allo.dtype not in FLOAT_DTYPES or (torch.is_grad_enabled() and any(x.requires_grad for x in args)):
        return False
    b = R_allo.shape[0] if R_allo.dim() == 3 else -1
    return (
        R_allo.shape[1:] == (3, 3)
        and uv.shape == (b, 2)
        and K.shape in ((3, 3), (b, 3, 3))
        and points.dim() == 2
        and points.shape[0] >= 1
        and points.shape[1] == 3
    )


def _lift_from_mask_box_torch(R_allo, uv, box_diagonal, K, points, reference_distance: float, iterations: int):
    """The PyTorch path of :func:`lift_from_mask_box` (differentiable, any device, any batching)."""
    target = box_diagonal.clamp(min=1.0)
    distance = torch.full_like(box_diagonal, float(reference_distance))
    R, t = lift_pose(R_allo, uv, distance, K)
    ray = t / distance[:, None]
    for _ in range(iterations):
        distance = distance * projected_box_diagonal(points, R, distance[:, None] * ray, K) / target
    return R, distance[:, None] * ray


def lift_network_outputs(
    R_allo: torch.Tensor,
    uv: torch.Tensor,
    mask: torch.Tensor,
    K: torch.Tensor,
    points: torch.Tensor,
    threshold: float = 0.5,
    reference_distance: float = 1000.0,
    iterations: int = 3,
    min_fraction: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The pose from a pose network's raw outputs, in float64, in one call:

    ``R_a = orthonormalize(R_allo)``, ``l^ = mask_box_diagonal(mask, threshold, min_fraction)``,
    ``R, t = lift_from_mask_box(R_a, uv, l^, K, points, reference_distance, iterations)``.

    Args:
        R_allo: (B, 3, 3) float, the network's allocentric rotation (float32 rotations are only
            orthonormal to ~1e-7; R_a is exactly so in float64).
        uv: (B, 2) float, the centroid in pixels of the image of K.
        mask: (B, H, W) or (B, 1, H, W) float, mask probabilities in that image.
        K: (3, 3) or (B, 3, 3) float64 intrinsics (e.g. the ROIs' K_roi).
        points: (N, 3) float64 model points, mm (e.g. the convex hull's vertices).
        threshold, reference_distance, iterations, min_fraction: as for :func:`mask_box_diagonal` and
            :func:`lift_from_mask_box`.

    Returns:
        ``(R_a, R, t)``: (B, 3, 3), (B, 3, 3) and (B, 3) mm, float64, on the device of the inputs;
        x_cam = R @ x_model + t.

    Without a gradient to compute, CPU tensors (R_allo, uv and mask of one dtype, float32 or
    float64) run one C++ kernel (cpp/geometry/lifting.cpp, ``lift_network_outputs``), which checks
    the values itself: the three functions' per-call Python cost was most of the lifting's time at
    batch 1. Otherwise the three public functions, which give the same values.
    """
    if _lift_kernels_apply(R_allo, uv, mask, K, points):
        if not (isinstance(iterations, int) and iterations >= 1):
            raise ValueError(f"iterations: expected an integer >= 1, got {iterations!r}")
        b = R_allo.shape[0]
        R_a, R, t = np.empty((b, 3, 3)), np.empty((b, 3, 3)), np.empty((b, 3))
        # numpy views, no copies: this Python side (~45 us at batch 1) still costs more than the kernel (~26 us)
        _core.lift_network_outputs(
            _array(R_allo),
            _array(uv),
            _array(mask),
            _array(K if K.dim() == 3 else K[None]),
            _array(points),
            float(threshold),
            float(reference_distance),
            iterations,
            _check_fraction(min_fraction),
            R_a,
            R,
            t,
        )
        return torch.from_numpy(R_a), torch.from_numpy(R), torch.from_numpy(t)
    f64 = torch.float64
    for name, x in (("R_allo", R_allo), ("uv", uv), ("mask", mask), ("K", K), ("points", points)):
        check_tensor(x, name)
    R_a = orthonormalize(R_allo.to(f64))
    diagonal = mask_box_diagonal(mask.to(f64), threshold, min_fraction)
    R, t = lift_from_mask_box(R_a, uv.to(f64), diagonal, K, points, reference_distance, iterations)
    return R_a, R, t


def _array(x: torch.Tensor) -> np.ndarray:
    """A C-contiguous numpy view of a CPU tensor (a copy only when it is not contiguous)."""
    a = (x.detach() if x.requires_grad else x).numpy()
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


def _lift_kernels_apply(R_allo, uv, mask, K, points) -> bool:
    """Whether :func:`lift_network_outputs` can run the fused kernel: CPU tensors, R_allo, uv and
    mask of one float dtype (float32 or float64), K and points float64, no gradient needed. The
    kernel checks shapes and values (ValueErrors naming the argument); anything else takes the
    public functions, which raise the documented errors."""
    args = (R_allo, uv, mask, K, points)
    for x in args:
        if type(x) is not torch.Tensor or not x.is_cpu:
            return False
    if not (
        R_allo.dtype == uv.dtype == mask.dtype
        and R_allo.dtype in (torch.float32, torch.float64)
        and K.dtype == points.dtype == torch.float64
    ):
        return False
    if K.dim() == 3 and not (R_allo.dim() == 3 and K.shape[0] == R_allo.shape[0]):
        return False  # the kernel would take a (1, 3, 3) K for any batch; the documented forms are (3, 3), (B, 3, 3)
    return not (torch.is_grad_enabled() and any(x.requires_grad for x in args))
