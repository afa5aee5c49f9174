"""VSD, the visible surface discrepancy (Hodan et al., ECCVW'16; BOP19's variant), with the core's renderer.

For an estimated and a ground-truth pose of one object in an image with a measured depth map D
(mm, 0 = no measurement), following the BOP toolkit's ``pose_error.vsd`` and ``visibility.py``:

1. the object's depth is rendered in both poses (:func:`pymeshpose.render.render`); the rest runs
   in one pass of the C++ core (``cpp/metrics/vsd.cpp``): the three depth maps become distance
   maps (distance from the camera centre, pixel (u, v) at integer coordinates);
2. visibility (``visib_mode = "bop19"``): a pixel of a rendering is visible where the rendering
   has the object and it is at most ``delta`` behind the measurement, or nothing was measured;
   the estimate's mask also takes the ground truth's visible pixels the estimate covers;
3. on the union U of the two visible masks, a pixel costs 1 where only one mask has it, or where
   the two renderings' distances differ by ``>= tau * diameter`` ("step" cost);
4. ``e(tau) = cost / |U|``, in [0, 1]; 1 for every tau when U is empty, or when the projections of
   the two bounding spheres do not overlap (the toolkit's shortcut, without rendering).

Pixel sampling: the toolkit's renderer samples pixel (x, y) at image coordinates (x + 0.5, y + 0.5)
of its K, ours at (x, y); ``toolkit_sampling=True`` (default) renders with the principal point
moved by half a pixel, so that both see the same surface point in every pixel.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["vsd"]


def _spheres_project_apart(radius: float, t_a: np.ndarray, t_b: np.ndarray) -> bool:
    """The toolkit's ``overlapping_sphere_projections``, negated (normalised image plane, no K)."""
    if t_a[2] == 0 or t_b[2] == 0:
        return True
    p_a, p_b = t_a / t_a[2], t_b / t_b[2]
    return not (np.linalg.norm(p_a[:2] - p_b[:2]) < radius * (1.0 / t_a[2] + 1.0 / t_b[2]))


def vsd(
    R_est: np.ndarray,
    t_est: np.ndarray,
    R_gt: np.ndarray,
    t_gt: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    diameter: float,
    *,
    delta: float = 15.0,
    taus: Sequence[float] = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05)),
    toolkit_sampling: bool = True,
) -> np.ndarray:
    """VSD of one estimate against one ground-truth pose (module docstring), one value per tau.

    Args:
        R_est, t_est, R_gt, t_gt: (3, 3) and (3,) poses, mm, model to camera.
        depth: (H, W) measured depth, mm (0 = none).
        K: (3, 3) intrinsics of the image.
        vertices, faces: the object's mesh (mm; BOP scores ``models_eval``).
        diameter: mm, > 0 (tau is a fraction of it).
        delta: mm, the visibility tolerance (15 for most BOP datasets, 5 for ITODD).
        taus: misalignment tolerances, fractions of the diameter.
        toolkit_sampling: sample pixels as the toolkit's renderer does (module docstring).

    Returns:
        (T,) float64 errors in [0, 1].
    """
    from pymeshpose import _core
    from pymeshpose.render import RenderObject, render

    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth: expected an (H, W) depth image, got shape {depth.shape}")
    if not (np.isfinite(diameter) and diameter > 0):
        raise ValueError(f"diameter: expected a finite number > 0 (mm), got {diameter!r}")
    taus = np.asarray(taus, dtype=np.float64).reshape(-1)
    t_est = np.asarray(t_est, np.float64).reshape(3)
    t_gt = np.asarray(t_gt, np.float64).reshape(3)
    if _spheres_project_apart(0.5 * diameter, t_est, t_gt):
        return np.ones(len(taus))
    K = np.asarray(K, np.float64)
    K_render = K.copy()
    if toolkit_sampling:
        K_render[0, 2] -= 0.5
        K_render[1, 2] -= 0.5
    h, w = depth.shape
    v = np.ascontiguousarray(vertices, np.float32)
    f = np.ascontiguousarray(faces, np.int64)

    def rendered(R, t):
        r = render(RenderObject(v, f, np.asarray(R, np.float64), t), K_render, h, w, outputs=("depth",))
        return np.ascontiguousarray(r.depth, dtype=np.float32)

    out = np.empty(len(taus), np.float64)
    _core.vsd_errors(
        np.ascontiguousarray(depth, dtype=np.float32),
        rendered(R_est, t_est),
        rendered(R_gt, t_gt),
        np.ascontiguousarray(K),
        float(delta),
        float(diameter),
        np.ascontiguousarray(taus),
        out,
    )
    return out
