"""The geodesic angle of a rotation: the one formula behind the evaluation's rotation error
(:func:`pymeshpose.metrics.rotation_error_deg`, numpy) and the training's
(:func:`pymeshpose.geometry.rotation_angle`, torch, differentiable)."""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch


def geodesic_angle(m, norm: Callable):
    """Angle in radians, in [0, pi], of each rotation ``m`` (..., 3, 3), a numpy array or a tensor.

    ``theta = atan2(|w|, (trace(m) - 1) / 2)`` with ``w = vee(m - m^T) / 2`` (so |w| = sin(theta)):
    accurate near 0 and near pi, where ``acos`` of the trace loses half the digits. Only ``m`` enters,
    so a slightly non-orthonormal relative rotation (e.g. LINEMOD's GT) is tolerated. Callers pass the
    relative rotation of a pair (``R1^T R2``, or ``R_est R_gt^T``: both have the same angle).

    Args:
        m: (..., 3, 3) float array or tensor.
        norm: ``norm(v)``, the Euclidean norm over the last axis in ``m``'s framework (the torch
            caller passes one with a finite gradient at 0).

    Returns:
        (...) angles, the type of ``m``.
    """
    if isinstance(m, torch.Tensor):
        stack, atan2 = torch.stack, torch.atan2
    else:
        stack, atan2 = np.stack, np.arctan2
    w = stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1) / 2
    cos = (m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2] - 1) / 2
    return atan2(norm(w), cos)
