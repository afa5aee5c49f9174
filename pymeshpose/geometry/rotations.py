"""Rotation helpers: nearest rotation, geodesic angle, axis-angle and 6D conversions, sampling.

Rotation matrices act on column vectors, x_cam = R @ x_model + t (BOP convention). Every function
takes any leading batch shape ``(...)``, keeps the input's dtype and device and is differentiable.
An axis-angle vector is ``omega = theta * k`` with unit axis ``k`` and angle ``theta`` in radians;
its matrix is Rodrigues' formula

    R = I + sin(theta) [k]x + (1 - cos(theta)) [k]x^2,   [k]x y = k x y (cross product).
"""

from __future__ import annotations

import torch

from pymeshpose import _core
from pymeshpose._checks import FLOAT_DTYPES, check_same, check_tensor
from pymeshpose.metrics.geodesic import geodesic_angle
from pymeshpose.ops.procrustes import _special_polar


def _check_matrices(R, name: str) -> torch.Tensor:
    check_tensor(R, name, dtypes=FLOAT_DTYPES)
    if R.dim() < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"{name}: expected shape (..., 3, 3), got {tuple(R.shape)}")
    return check_tensor(R, name, finite=True)


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix: ``skew(v) @ y == torch.linalg.cross(v, y)``.

    Args:
        v: (..., 3) float.

    Returns:
        (..., 3, 3), same dtype and device: [[0, -v_z, v_y], [v_z, 0, -v_x], [-v_y, v_x, 0]].
    """
    check_tensor(v, "v", dtypes=FLOAT_DTYPES)
    if v.dim() < 1 or v.shape[-1] != 3:
        raise ValueError(f"v: expected shape (..., 3), got {tuple(v.shape)}")
    return _skew(v)


def _skew(v: torch.Tensor) -> torch.Tensor:
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], -1).unflatten(-1, (3, 3))


def orthonormalize(R: torch.Tensor) -> torch.Tensor:
    """Nearest rotation (Frobenius norm) to each 3x3 matrix.

    ``R = U diag(1, 1, det(U V^T)) V^T`` for ``M = U S V^T``: the special polar factor, the same
    map (with the same finite analytic backward) as :func:`pymeshpose.ops.procrustes` applies to its
    covariance. Use it to clean rotations read from files (BOP ground truth has
    |det(R) - 1| up to 0.014) or predicted by a network. The zero matrix maps to I.

    Args:
        R: (..., 3, 3) float32/float64, finite.

    Returns:
        (..., 3, 3), same dtype and device, orthonormal with det +1.

    Without a gradient to compute, CPU tensors run the C++ kernel (cpp/geometry/rotations.cpp,
    Eigen's JacobiSVD; it checks the values itself); otherwise PyTorch's SVD with the analytic backward.
    """
    if isinstance(R, torch.Tensor) and R.device.type == "cpu" and not (torch.is_grad_enabled() and R.requires_grad):
        check_tensor(R, "R", dtypes=FLOAT_DTYPES)
        if R.dim() < 2 or R.shape[-2:] != (3, 3):
            raise ValueError(f"R: expected shape (..., 3, 3), got {tuple(R.shape)}")
        out = torch.empty(R.shape, dtype=R.dtype)
        _core.special_polar_forward(R.detach().reshape(-1, 3, 3).contiguous().numpy(), out.view(-1, 3, 3).numpy())
        return out
    _check_matrices(R, "R")
    flat = R.reshape(-1, 3, 3)
    return _special_polar(flat).reshape(R.shape)


def rotation_angle(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Geodesic angle between rotations: the angle of ``R1^T R2``, in radians, in [0, pi].

    ``theta = atan2(|w|, (trace(R1^T R2) - 1) / 2)`` with ``w = vee(R1^T R2 - R2^T R1) / 2`` (so
    |w| = sin(theta); :func:`pymeshpose.metrics.geodesic.geodesic_angle`, the evaluation's formula
    too): accurate near 0 and near pi, where ``acos`` of the trace loses half the digits. For
    rotations, ``||R1 - R2||_F = 2 sqrt(2) sin(theta / 2)``, so the paper's loss
    ``arcsin(||R1 - R2||_F / (2 sqrt(2)))`` equals ``theta / 2``. The gradient is finite everywhere
    (0 at theta = 0, where the angle is not differentiable).

    Args:
        R1, R2: (..., 3, 3) float32/float64 rotations (broadcastable leading shapes), same dtype and
            device; slightly non-orthonormal input is tolerated (the formula uses only R1^T R2).

    Returns:
        (...) angle in radians, same dtype and device.
    """
    _check_matrices(R1, "R1")
    _check_matrices(R2, "R2")
    check_same(R1, "R1", R2=R2)
    return geodesic_angle(R1.mT @ R2, _safe_norm)


def _safe_norm(v: torch.Tensor) -> torch.Tensor:
    """|v| over the last dimension with a zero (not NaN) gradient at v = 0."""
    sq = v.square().sum(-1)
    nonzero = sq > 0
    return torch.where(nonzero, torch.sqrt(torch.where(nonzero, sq, torch.ones_like(sq))), torch.zeros_like(sq))


def axis_angle_to_matrix(omega: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of an axis-angle vector (Rodrigues' formula, module docstring).

    Written as ``R = I + a(theta) [omega]x + b(theta) [omega]x^2`` with ``a = sin(theta) / theta``
    and ``b = (1 - cos(theta)) / theta^2``, which switch to their Taylor series for small theta, so
    the value and the gradient are accurate at and near omega = 0.

    Args:
        omega: (..., 3) float32/float64, radians (angle = |omega|, axis = omega / |omega|).

    Returns:
        (..., 3, 3), same dtype and device.
    """
    check_tensor(omega, "omega", dtypes=FLOAT_DTYPES)
    if omega.dim() < 1 or omega.shape[-1] != 3:
        raise ValueError(f"omega: expected shape (..., 3), got {tuple(omega.shape)}")
    check_tensor(omega, "omega", finite=True)
    t2 = omega.square().sum(-1)
    small = t2 < _small_angle_sq(omega.dtype)
    t2_safe = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2_safe)
    a = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - torch.cos(t)) / t2_safe)
    k = _skew(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def _small_angle_sq(dtype: torch.dtype) -> float:
    # below this theta^2, the series' first omitted term (theta^6 / 5040) is under the dtype's eps
    return 1e-4 if dtype == torch.float32 else 1e-2


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Axis-angle vector of a rotation matrix (inverse of :func:`axis_angle_to_matrix`).

    The angle is ``theta = atan2(|w|, (trace(R) - 1) / 2)`` in [0, pi] with
    ``w = vee(R - R^T) / 2 = sin(theta) k``. For theta < pi / 2 the vector is ``w theta / sin(theta)``
    (series for small theta); otherwise the axis comes from the symmetric part,
    ``(R + R^T) / 2 - cos(theta) I = (1 - cos(theta)) k k^T`` (its largest column, normalised, signed
    by w), which stays accurate up to theta = pi. At theta = pi exactly, both ``k`` and ``-k`` are
    valid; the sign returned is then that of the largest axis component's column.

    Args:
        R: (..., 3, 3) float32/float64 rotation matrices.

    Returns:
        omega: (..., 3), same dtype and device, |omega| in [0, pi].
    """
    _check_matrices(R, "R")
    w = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1) / 2
    cos = (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    sin = _safe_norm(w)
    theta = torch.atan2(sin, cos)
    # small and moderate angles: omega = w * theta / sin(theta)
    # (the denominators of the branch not taken are replaced by 1 so its gradient stays finite)
    t2 = theta.square()
    small = t2 < _small_angle_sq(R.dtype)
    far_mask = cos < 0
    sin_safe = torch.where(small | far_mask, torch.ones_like(sin), sin)
    factor = torch.where(small, 1 + t2 / 6 + 7 * t2 * t2 / 360, theta / sin_safe)
    near = w * factor[..., None]
    # large angles: axis from the symmetric part, whose chosen column has norm >= (1 - cos) / 3
    sym = (R + R.mT) / 2 - cos[..., None, None] * torch.eye(3, dtype=R.dtype, device=R.device)
    col = sym.diagonal(dim1=-2, dim2=-1).argmax(-1)
    axis = torch.take_along_dim(sym, col[..., None, None].expand(*col.shape, 3, 1), -1).squeeze(-1)
    norm = _safe_norm(axis)
    axis = axis / torch.where(far_mask & (norm > 0), norm, torch.ones_like(norm))[..., None]
    sign = torch.where((axis * w).sum(-1) < 0, -torch.ones_like(cos), torch.ones_like(cos))
    far = axis * (sign * theta)[..., None]
    return torch.where(far_mask[..., None], far, near)


def random_rotations(
    n: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Rotations drawn uniformly (Haar measure) on SO(3).

    Normalised 4D Gaussian vectors are uniform unit quaternions q = (w, x, y, z), mapped to
    ``R = I + 2 w [u]x + 2 [u]x^2`` with u = (x, y, z) (the double cover makes R uniform).

    Args:
        n: number of rotations, >= 0.
        generator: optional torch.Generator for reproducible draws (on ``device``).
        dtype: float32 or float64.
        device: where to create them (default: the generator's device, else CPU).

    Returns:
        (n, 3, 3) of ``dtype`` on ``device``.
    """
    if not isinstance(n, int) or isinstance(n, bool) or n < 0:
        raise ValueError(f"n: expected an integer >= 0, got {n!r}")
    if dtype not in FLOAT_DTYPES:
        raise TypeError(f"dtype: expected float32 or float64, got {str(dtype).replace('torch.', '')}")
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"generator: expected a torch.Generator or None, got {type(generator).__name__}")
    if device is None:
        device = generator.device if generator is not None else torch.device("cpu")
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64, device=device)
    # a zero draw has probability 0; replace it rather than divide by 0
    q = torch.where(q.square().sum(-1, keepdim=True) > 0, q, torch.tensor([1.0, 0, 0, 0], dtype=q.dtype, device=device))
    q = q / q.norm(dim=-1, keepdim=True)
    k = _skew(q[:, 1:])
    eye = torch.eye(3, dtype=q.dtype, device=device)
    return (eye + 2 * q[:, :1, None] * k + 2 * (k @ k)).to(dtype)


def rotation_6d_to_matrix(x: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of a 6D vector: Gram-Schmidt on its two 3-vectors (Zhou et al., CVPR 2019).

    ``x = (a1, a2)`` gives the columns b1 = a1 / |a1|, b2 = the unit part of a2 orthogonal to b1,
    b3 = b1 x b2. The map is continuous and onto SO(3), which is why networks regress it more easily
    than quaternions or angles; :func:`matrix_to_rotation_6d` is its right inverse.

    Args:
        x: (..., 6) float; a1 must be nonzero and a2 not parallel to it.

    Returns:
        (..., 3, 3) of the input's dtype.
    """
    check_tensor(x, "x", dtypes=FLOAT_DTYPES, finite=True)
    if x.dim() < 1 or x.shape[-1] != 6:
        raise ValueError(f"x: expected shape (..., 6), got {tuple(x.shape)}")
    eps = torch.finfo(x.dtype).tiny
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(eps)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(eps)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """The 6D vector of a rotation: its first two columns, ``(R[..., :, 0], R[..., :, 1])``.

    Args:
        R: (..., 3, 3) float rotation matrices.

    Returns:
        (..., 6), ``rotation_6d_to_matrix(matrix_to_rotation_6d(R)) == R``.
    """
    R = _check_matrices(R, "R")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)
