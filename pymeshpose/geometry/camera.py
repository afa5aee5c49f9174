"""Pinhole camera: projection, the rotation onto a pixel's ray, allocentric <-> egocentric poses.

Conventions (BOP / OpenCV), written once here:

* A pose maps model to camera, ``x_cam = R @ x_model + t``, in millimetres.
* ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (s, the skew, is usually 0). A camera-frame point
  (x, y, z) with z > 0 projects to ``(u, v) = (fx x / z + s y / z + cx, fy y / z + cy)``; u points
  right, v down, and integer coordinates are pixel centres (the pixel in row i, column j has its
  centre at (u, v) = (j, i)).
* The ray through pixel (u, v) is ``r = K^-1 (u, v, 1) / |K^-1 (u, v, 1)|`` (unit, r_z > 0).
* ``R_c`` is the rotation taking the optical axis a = (0, 0, 1) onto r by the shortest arc
  (Rodrigues, as in the paper): with ``v = a x r``,

      R_c = I + [v]x + [v]x^2 / (1 + a . r),

  defined for every ray in front of the camera (a . r = r_z > 0).
* Allocentric rotation ``R_a``: the object's rotation as seen by a virtual camera looking straight
  at it (its optical axis through the object's centroid). Egocentric (true camera-frame) pose:
  ``R = R_c R_a``, ``t = R_c (0, 0, d) = d r`` for a centroid at distance d (mm) from the camera
  centre along the ray r.

All functions are differentiable and take (B, ...) batches or single items; a single K (3, 3) is
shared by the batch. On CPU, the rays and R_c (forward and analytic backward) and gradient-free
projection run in C++ (cpp/geometry/camera.cpp); other devices use the same formulas in PyTorch.
"""

from __future__ import annotations

import torch

from pymeshpose import _core
from pymeshpose._checks import FLOAT_DTYPES, check_pinhole, check_same, check_tensor
from pymeshpose.geometry.rotations import _skew


def _check_intrinsics(K, ref: torch.Tensor, ref_name: str) -> torch.Tensor:
    """Validates K (3, 3) or (B, 3, 3): finite, pinhole (last row (0, 0, 1)), invertible.

    On CPU the values are checked by the C++ kernels (same messages), here only type and shape.
    """
    check_tensor(K, "K", dtypes=FLOAT_DTYPES)
    if K.dim() not in (2, 3) or K.shape[-2:] != (3, 3):
        raise ValueError(f"K: expected shape (3, 3) or (B, 3, 3), got {tuple(K.shape)}")
    check_same(ref, ref_name, K=K)
    if K.device.type == "cpu":
        return K
    return _check_intrinsic_values(K)


def _check_intrinsic_values(K: torch.Tensor) -> torch.Tensor:
    """The values of K off the CPU: the package's pinhole rule, on a host copy of the 3x3 matrices."""
    check_tensor(K, "K", finite=True)
    if K.numel():
        check_pinhole(K.detach().reshape(-1, 3, 3), batched=True)
    return K


def _batch_size(name_shapes: dict[str, tuple[torch.Tensor, int]]) -> tuple[int | None, bool]:
    """Common batch size of the given (tensor, unbatched ndim) arguments; None if none is batched."""
    size = None
    for name, (x, ndim) in name_shapes.items():
        if x is not None and x.dim() == ndim + 1:
            if size is not None and x.shape[0] != size[1]:
                raise ValueError(f"{name}: expected batch size {size[1]} (that of {size[0]}), got {x.shape[0]}")
            size = size or (name, x.shape[0])
    return (None, False) if size is None else (size[1], True)


def _check_pixels(uv, name: str = "uv") -> torch.Tensor:
    check_tensor(uv, name, dtypes=FLOAT_DTYPES)
    if uv.dim() not in (1, 2) or uv.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (2,) or (B, 2), got {tuple(uv.shape)}")
    return check_tensor(uv, name, finite=True)


def pixel_rays(uv: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Unit rays ``r = K^-1 (u, v, 1) / |K^-1 (u, v, 1)|`` through pixels (camera frame, r_z > 0).

    Args:
        uv: (B, 2) or (2,) float, pixels (integer coordinates are pixel centres).
        K: (3, 3) or (B, 3, 3) pinhole intrinsics, same dtype and device.

    Returns:
        (B, 3) (or (3,) if neither input is batched) unit vectors, same dtype and device.
    """
    _check_pixels(uv)
    _check_intrinsics(K, uv, "uv")
    _batch_size({"uv": (uv, 1), "K": (K, 2)})
    return _ray_frame(uv, K)[0]


def _ray_frame(uv: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(r, R_c) for checked uv (B, 2) / (2,) and K (3, 3) / (B, 3, 3): C++ on CPU, torch elsewhere."""
    if uv.device.type != "cpu":
        return _ray_frame_torch(uv, K)
    batched = uv.dim() == 2 or K.dim() == 3
    u, k = (uv if uv.dim() == 2 else uv[None]), (K if K.dim() == 3 else K[None])
    if u.shape[0] == 1 and k.shape[0] != 1:  # also a batch of 0 cameras
        u = u.expand(k.shape[0], 2)
    rays, rot = _RayRotationCore.apply(u.contiguous(), k.contiguous())
    return (rays, rot) if batched else (rays[0], rot[0])


def _ray_frame_torch(uv: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    p = torch.cat([uv, torch.ones_like(uv[..., :1])], -1)
    if K.dim() == 3 or uv.dim() == 2:
        Kb = K if K.dim() == 3 else K.expand(uv.shape[0], 3, 3)
        pb = p if p.dim() == 2 else p.expand(K.shape[0], 3)
        d = torch.linalg.solve(Kb, pb)
    else:
        d = torch.linalg.solve(K, p)
    r = d / d.norm(dim=-1, keepdim=True)
    return r, _rotation_onto_ray(r)


def _ray_rotation_torch(uv: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """The PyTorch path of :func:`ray_rotation` on any device (tests call it on CPU)."""
    _check_pixels(uv)
    _check_intrinsics(K, uv, "uv")
    _check_intrinsic_values(K)
    _batch_size({"uv": (uv, 1), "K": (K, 2)})
    return _ray_frame_torch(uv, K)[1]


def _empty_like_none(t: torch.Tensor | None, ref: torch.Tensor):
    return (torch.empty(0, dtype=ref.dtype) if t is None else t).numpy()


class _RayRotationCore(torch.autograd.Function):
    """C++ forward and analytic backward (cpp/geometry/camera.hpp) of (r, R_c) on CPU tensors."""

    @staticmethod
    def forward(ctx, uv, K):
        b = uv.shape[0]
        rays = torch.empty(b, 3, dtype=uv.dtype)
        rot = torch.empty(b, 3, 3, dtype=uv.dtype)
        _core.ray_rotation_forward(uv.detach().numpy(), K.detach().numpy(), rays.numpy(), rot.numpy())
        ctx.save_for_backward(uv, K)
        return rays, rot

    @staticmethod
    def backward(ctx, grad_rays, grad_rot):
        uv, K = ctx.saved_tensors
        need_uv, need_K = ctx.needs_input_grad
        g_uv = torch.empty_like(uv) if need_uv else None
        g_K = torch.empty_like(K) if need_K else None
        _core.ray_rotation_backward(
            uv.detach().numpy(),
            K.detach().numpy(),
            grad_rays.contiguous().numpy(),
            grad_rot.contiguous().numpy(),
            _empty_like_none(g_uv, uv),
            _empty_like_none(g_K, uv),
        )
        return g_uv, g_K


def _rotation_onto_ray(r: torch.Tensor) -> torch.Tensor:
    """R_c = I + [v]x + [v]x^2 / (1 + r_z), v = (0, 0, 1) x r, for unit rays r (..., 3), r_z > 0."""
    v = torch.stack([-r[..., 1], r[..., 0], torch.zeros_like(r[..., 0])], -1)
    k = _skew(v)
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    return eye + k + (k @ k) / (1 + r[..., 2])[..., None, None]


def ray_rotation(uv: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Rotation ``R_c`` taking the optical axis (0, 0, 1) onto the ray through pixel ``uv``.

    ``R_c = I + [v]x + [v]x^2 / (1 + a . r)``, ``v = a x r``, ``r = K^-1 (u, v, 1) / |.|`` (module
    docstring); ``R_c @ (0, 0, 1) == r`` and ``R_c = I`` at the principal point (cx, cy).
    Differentiable w.r.t. uv and K.

    Args:
        uv: (B, 2) or (2,) float32/float64, pixels (integer coordinates are pixel centres).
        K: (3, 3) or (B, 3, 3) pinhole intrinsics, same dtype and device.

    Returns:
        R_c: (B, 3, 3) (or (3, 3) if neither input is batched), same dtype and device.

    Raises:
        TypeError: non-tensor or non-float input, mismatched dtypes.
        ValueError: wrong shapes, NaN/inf, K singular or not of the pinhole form, mismatched batch
            sizes or devices.
    """
    _check_pixels(uv)
    _check_intrinsics(K, uv, "uv")
    _batch_size({"uv": (uv, 1), "K": (K, 2)})
    return _ray_frame(uv, K)[1]


def lift_pose(
    R_allo: torch.Tensor, uv: torch.Tensor, distance: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Egocentric pose from an allocentric rotation, the centroid's pixel and its distance.

    ``R = R_c R_a``, ``t = R_c (0, 0, d) = d r`` with R_c = :func:`ray_rotation` (uv, K).

    Args:
        R_allo: (B, 3, 3) or (3, 3) float, allocentric rotation R_a.
        uv: (B, 2) or (2,), pixel of the projected centroid (integer coordinates are pixel centres).
        distance: (B,) or () > 0, mm, distance d from the camera centre to the centroid (along the
            ray, not the depth z; z = d r_z).
        K: (3, 3) or (B, 3, 3) pinhole intrinsics.
        All the same dtype and device.

    Returns:
        R: (B, 3, 3) (or (3, 3)) and t: (B, 3) (or (3,)), mm, camera frame;
        x_cam = R @ x_model + t.
    """
    _check_rotations(R_allo, "R_allo")
    _check_pixels(uv)
    check_tensor(distance, "distance", dtypes=FLOAT_DTYPES)
    if distance.dim() > 1:
        raise ValueError(f"distance: expected shape () or (B,), got {tuple(distance.shape)}")
    check_same(R_allo, "R_allo", uv=uv, distance=distance)
    check_tensor(distance, "distance", finite=True)
    if distance.numel() and not bool((distance > 0).all()):
        raise ValueError(
            f"distance: expected values > 0 (mm, in front of the camera), got min {distance.min().item():g}"
        )
    _check_intrinsics(K, R_allo, "R_allo")
    b, is_batched = _batch_size({"R_allo": (R_allo, 2), "uv": (uv, 1), "distance": (distance, 0), "K": (K, 2)})
    r, Rc = _ray_frame(uv, K)
    if is_batched:
        r, Rc = r.expand(b, 3), Rc.expand(b, 3, 3)
    return Rc @ R_allo, distance[..., None] * r


def allo_to_ego(R_allo: torch.Tensor, uv_or_t: torch.Tensor, K: torch.Tensor | None = None) -> torch.Tensor:
    """Egocentric rotation ``R = R_c R_a`` from an allocentric one.

    Args:
        R_allo: (B, 3, 3) or (3, 3) float, allocentric rotation R_a.
        uv_or_t: either (B, 2) / (2,) pixels of the centroid (then K is required), or (B, 3) / (3,)
            the translation t (mm, camera frame, t_z > 0; its direction is the ray, K is not used).
        K: (3, 3) or (B, 3, 3) pinhole intrinsics, needed for pixels.

    Returns:
        R: (B, 3, 3) (or (3, 3)), same dtype and device; x_cam = R @ x_model + t.
    """
    _check_rotations(R_allo, "R_allo")
    check_tensor(uv_or_t, "uv_or_t", dtypes=FLOAT_DTYPES)
    check_same(R_allo, "R_allo", uv_or_t=uv_or_t)
    if uv_or_t.dim() in (1, 2) and uv_or_t.shape[-1] == 2:
        if K is None:
            raise ValueError("K: expected the (3, 3) intrinsics when uv_or_t holds pixels (last dimension 2), got None")
        _check_pixels(uv_or_t, "uv_or_t")
        _check_intrinsics(K, R_allo, "R_allo")
        _batch_size({"R_allo": (R_allo, 2), "uv_or_t": (uv_or_t, 1), "K": (K, 2)})
        return _ray_frame(uv_or_t, K)[1] @ R_allo
    elif uv_or_t.dim() in (1, 2) and uv_or_t.shape[-1] == 3:
        _check_translations(uv_or_t, "uv_or_t")
        _batch_size({"R_allo": (R_allo, 2), "uv_or_t": (uv_or_t, 1)})
        return _rotation_onto_ray(uv_or_t / uv_or_t.norm(dim=-1, keepdim=True)) @ R_allo
    raise ValueError(f"uv_or_t: expected shape (B, 2) / (2,) (pixels) or (B, 3) / (3,) (t), got {tuple(uv_or_t.shape)}")


def ego_to_allo(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Allocentric rotation ``R_a = R_c^T R`` of an egocentric pose, R_c the rotation onto t / |t|.

    Args:
        R: (B, 3, 3) or (3, 3) float, egocentric rotation.
        t: (B, 3) or (3,), mm, camera frame, t_z > 0 (in front of the camera); same dtype and device.

    Returns:
        R_a: (B, 3, 3) (or (3, 3)), same dtype and device.
    """
    _check_rotations(R, "R")
    _check_translations(t, "t")
    check_same(R, "R", t=t)
    _batch_size({"R": (R, 2), "t": (t, 1)})
    return _rotation_onto_ray(t / t.norm(dim=-1, keepdim=True)).mT @ R


def project(
    points: torch.Tensor, K: torch.Tensor, R: torch.Tensor | None = None, t: torch.Tensor | None = None
) -> torch.Tensor:
    """Pixel coordinates of 3D points: ``x_cam = R @ x + t``, ``(u, v) = (K x_cam)_{0,1} / z_cam``.

    With K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]: ``u = fx x/z + s y/z + cx``, ``v = fy y/z + cy``;
    integer coordinates are pixel centres (OpenCV / BOP). Points with z_cam <= 0 (at or behind the
    camera centre) have no image: their (u, v) is NaN (with a zero gradient), so a batch never
    fails on them; filter with ``torch.isnan(uv).any(-1)``.

    Args:
        points: (N, 3) or (B, N, 3) float32/float64, mm; model frame if R/t are given, else camera
            frame.
        K: (3, 3) or (B, 3, 3) pinhole intrinsics.
        R: optional (3, 3) or (B, 3, 3) rotation (default I).
        t: optional (3,) or (B, 3) translation, mm (default 0).
        All the same dtype and device.

    Returns:
        uv: (N, 2), or (B, N, 2) if any input is batched; pixels, same dtype and device.

    On CPU, when no gradient is needed, this is one fused C++ pass over the points (K and the pose
    folded into one 3x4 map); otherwise a differentiable PyTorch computation.
    """
    _check_projection(points, K, R, t)
    needs_grad = torch.is_grad_enabled() and any(x is not None and x.requires_grad for x in (points, K, R, t))
    if points.device.type == "cpu" and not needs_grad:
        return _project_core(points, K, R, t)
    return _project_values_checked(points, K, R, t)


def _project_torch(points, K, R=None, t=None) -> torch.Tensor:
    """The PyTorch path of :func:`project` (any device, differentiable; tests call it on CPU)."""
    _check_projection(points, K, R, t)
    return _project_values_checked(points, K, R, t)


def _check_projection(points, K, R, t) -> None:
    check_tensor(points, "points", dtypes=FLOAT_DTYPES)
    if points.dim() not in (2, 3) or points.shape[-1] != 3:
        raise ValueError(f"points: expected shape (N, 3) or (B, N, 3), got {tuple(points.shape)}")
    _check_intrinsics(K, points, "points")
    if R is not None:
        check_tensor(R, "R", dtypes=FLOAT_DTYPES)
        if R.dim() not in (2, 3) or R.shape[-2:] != (3, 3):
            raise ValueError(f"R: expected shape (3, 3) or (B, 3, 3), got {tuple(R.shape)}")
        check_same(points, "points", R=R)
    if t is not None:
        check_tensor(t, "t", dtypes=FLOAT_DTYPES)
        if t.dim() not in (1, 2) or t.shape[-1] != 3:
            raise ValueError(f"t: expected shape (3,) or (B, 3), got {tuple(t.shape)}")
        check_same(points, "points", t=t)
    _batch_size({"points": (points, 2), "K": (K, 2), "R": (R, 2), "t": (t, 1)})


def _project_core(points, K, R, t) -> torch.Tensor:
    """One fused C++ pass (no autograd): uv = (K (R x + t))_{0,1} / z_cam, NaN where z_cam <= 0."""
    dt = points.dtype
    args = [
        points if points.dim() == 3 else points[None],
        K if K.dim() == 3 else K[None],
        torch.eye(3, dtype=dt)[None] if R is None else R if R.dim() == 3 else R[None],
        torch.zeros(1, 3, dtype=dt) if t is None else t if t.dim() == 2 else t[None],
    ]
    b = next((a.shape[0] for a in args if a.shape[0] != 1), 1)
    batched = points.dim() == 3 or K.dim() == 3 or (R is not None and R.dim() == 3) or (t is not None and t.dim() == 2)
    uv = torch.empty(b, points.shape[-2], 2, dtype=dt)
    _core.project_points(*(a.detach().contiguous().numpy() for a in args), uv.numpy())
    return uv if batched else uv[0]


def _project_values_checked(points, K, R, t) -> torch.Tensor:
    check_tensor(points, "points", finite=True)
    _check_intrinsic_values(K)
    if R is not None:
        check_tensor(R, "R", finite=True)
    if t is not None:
        check_tensor(t, "t", finite=True)
    x = points
    if R is not None:
        x = x @ R.mT
    if t is not None:
        x = x + t[..., None, :]
    z = x[..., 2:]
    front = z > 0
    z_safe = torch.where(front, z, torch.ones_like(z))
    uvw = (x / z_safe) @ K.mT
    return torch.where(front, uvw[..., :2], torch.full_like(uvw[..., :2], float("nan")))


def _check_rotations(R, name: str) -> torch.Tensor:
    check_tensor(R, name, dtypes=FLOAT_DTYPES)
    if R.dim() not in (2, 3) or R.shape[-2:] != (3, 3):
        raise ValueError(f"{name}: expected shape (3, 3) or (B, 3, 3), got {tuple(R.shape)}")
    return check_tensor(R, name, finite=True)


def _check_translations(t, name: str) -> torch.Tensor:
    check_tensor(t, name, dtypes=FLOAT_DTYPES)
    if t.dim() not in (1, 2) or t.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (3,) or (B, 3), got {tuple(t.shape)}")
    check_tensor(t, name, finite=True)
    if t.numel() and not bool((t[..., 2] > 0).all()):
        raise ValueError(f"{name}: expected t_z > 0 (in front of the camera), got min t_z {t[..., 2].min().item():g}")
    return t
