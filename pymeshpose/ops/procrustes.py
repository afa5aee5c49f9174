"""Differentiable weighted orthogonal Procrustes (Kabsch): the rotation aligning two 3D point sets.

CPU tensors run the C++ kernel (cpp/geometry/procrustes.cpp, batched and threaded over B); other
devices run an equivalent PyTorch path with the same analytic backward.
"""

from __future__ import annotations

import numpy as np
import torch

from pymeshpose import _core
from pymeshpose._checks import FLOAT_DTYPES, batched, check_same, check_tensor

# Relative floor of the backward's denominators s'_i + s'_j (equals kProcrustesDamping in C++).
DAMPING = 1e-6
_AUX = 28  # kProcrustesAux in cpp/geometry/procrustes.hpp


def procrustes(src: torch.Tensor, dst: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    r"""Proper rotation best aligning ``src`` to ``dst`` in the weighted least-squares sense.

    Solves, for each batch item, with weights :math:`w_i \ge 0`, :math:`W = \sum_i w_i` and the
    weighted centroids :math:`c = \sum_i w_i p_i / W`:

    .. math::
        R = \arg\min_{R \in SO(3)} \sum_i w_i \| R (src_i - c_{src}) - (dst_i - c_{dst}) \|^2 .

    With :math:`x_i = src_i - c_{src}`, :math:`y_i = dst_i - c_{dst}`:

    .. math::
        M = \sum_i w_i y_i x_i^T = U S V^T, \quad d = \det(U V^T), \quad
        R = U \,\mathrm{diag}(1, 1, d)\, V^T, \quad s' = (s_1, s_2, d\, s_3),

    so ``dst ~ src @ R.mT + t`` with ``t = c_dst - R c_src`` (the optimal translation). The
    paper's allocentric rotation (:math:`\hat V = R_a V_{can}`) is
    ``procrustes(canonical_vertices, reconstructed_vertices)``.

    Backward (analytic; the derivative of the special polar factor of :math:`M`). Writing
    :math:`dR = R\,\Omega` with :math:`\Omega` skew, :math:`M = R P`, :math:`P = V \mathrm{diag}(s') V^T`
    gives :math:`(V^T \Omega V)_{ij} (s'_i + s'_j) = (V^T (R^T dM - dM^T R) V)_{ij}`, hence for
    :math:`G = \partial L / \partial R`:

    .. math::
        B = V^T R^T G V, \quad
        K_{ij} = \frac{B_{ij} - B_{ji}}{\max(s'_i + s'_j,\ \epsilon\, s'_1)}, \quad
        \frac{\partial L}{\partial M} = R V K V^T,

        \frac{\partial L}{\partial dst_i} = w_i \frac{\partial L}{\partial M} x_i, \quad
        \frac{\partial L}{\partial src_i} = w_i \Big(\frac{\partial L}{\partial M}\Big)^T y_i, \quad
        \frac{\partial L}{\partial w_i} = y_i^T \frac{\partial L}{\partial M} x_i

    (the centroid terms vanish because :math:`\sum_i w_i x_i = \sum_i w_i y_i = 0`). Only sums
    :math:`s'_i + s'_j` appear, never the :math:`1 / (s_i^2 - s_j^2)` of autograd through
    ``torch.linalg.svd``, so the gradient is exact and finite for repeated singular values (identical
    or isotropic point sets), a zero singular value (planar points) and reflections (:math:`d = -1`).
    Since :math:`s'_1 \ge s'_2 \ge |s'_3|`, the sums vanish only where the rotation is not unique
    (collinear points; or :math:`d = -1` with :math:`s_2 = s_3`); there the damping
    :math:`\epsilon` = ``DAMPING`` = 1e-6 (relative to :math:`s_1`) floors the denominator, so the
    gradient stays finite (but large).

    Precision: both paths work on coordinates relative to each item's first point (no loss of
    accuracy far from the origin). The 3x3 SVD and the backward's 3x3 algebra are float64 for every
    input dtype. The CPU kernel forms :math:`M` in float64 for float64 input; for float32 input it
    forms the per-point products and 64-point partial sums in float32 and the rest in float64, so
    the error of R stays at float32 rounding (~1e-7) for any N. The PyTorch path (non-CPU devices)
    forms :math:`M` with a float32 ``bmm`` for float32 input, whose error grows with N (~4e-6 at
    N = 1e5); pass float64 where that matters.

    Degenerate input: fewer than 3 points raise ValueError. An item with :math:`M = 0` (total
    weight 0, or all its src or all its dst points equal) gets :math:`R = I` and zero gradients.
    Collinear points give one of the minimising rotations (any rotation about the line can be
    added) with finite, damped gradients.

    Args:
        src: (B, N, 3) or (N, 3) float32/float64, source points (e.g. canonical mesh vertices, model
            frame, mm); N >= 3.
        dst: same shape, dtype and device as ``src``: the corresponding target points.
        weights: optional (B, N) or (N,) (shared by the batch) non-negative finite per-point weights,
            same dtype and device; None means w_i = 1.

    Returns:
        R: (B, 3, 3) (or (3, 3) for (N, 3) input), same dtype and device as ``src``, det(R) = +1.

    Raises:
        TypeError: a non-tensor or non-float argument, or mismatched dtypes.
        ValueError: wrong shapes, N < 3, NaN/inf, negative weights, mismatched devices.
    """
    if weights is None and _plain_cpu_batch(src, dst):
        # the common case (training, inference) without the Python checks: the kernel checks the values
        return _apply_core(src, dst)
    on_cpu = isinstance(src, torch.Tensor) and src.device.type == "cpu"
    # the C++ kernel validates the values (NaN/inf, negative weights) in its own pass
    src, dst, weights, squeeze = _prepare(src, dst, weights, check_values=not on_cpu)
    if on_cpu:
        rot = _ProcrustesCore.apply(src, dst, weights)
    else:
        rot = _ProcrustesTorch.apply(src, dst, weights)
    return rot.squeeze(0) if squeeze else rot


def _plain_cpu_batch(src, dst) -> bool:
    """Contiguous (B, N >= 3, 3) CPU tensors of one float dtype: nothing for :func:`_prepare` to do
    or refuse but the values, which the C++ kernel checks (ValueError naming src or dst)."""
    return (
        type(src) is torch.Tensor
        and type(dst) is torch.Tensor
        and src.is_cpu
        and dst.is_cpu
        and src.dtype in FLOAT_DTYPES
        and dst.dtype == src.dtype
        and src.dim() == 3
        and src.shape == dst.shape
        and src.shape[1] >= 3
        and src.shape[2] == 3
        and src.is_contiguous()
        and dst.is_contiguous()
    )


def _procrustes_torch(src: torch.Tensor, dst: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """The PyTorch path of :func:`procrustes` on any device (used on non-CPU devices; tests call it on CPU)."""
    src, dst, weights, squeeze = _prepare(src, dst, weights)
    rot = _ProcrustesTorch.apply(src, dst, weights)
    return rot.squeeze(0) if squeeze else rot


def _prepare(src, dst, weights, check_values: bool = True):
    unbatched = isinstance(src, torch.Tensor) and src.dim() == 2
    check_tensor(src, "src", shape=("N", 3) if unbatched else ("B", "N", 3), finite=check_values)
    check_tensor(dst, "dst")
    check_same(src, "src", dst=dst)
    if dst.shape != src.shape:
        raise ValueError(f"dst: expected shape {tuple(src.shape)} (that of src), got {tuple(dst.shape)}")
    check_tensor(dst, "dst", finite=check_values)
    n = src.shape[-2]
    if n < 3:
        raise ValueError(f"src: expected N >= 3 points (fewer give no unique rotation), got N = {n}")
    src, squeeze = batched(src, 3)
    dst, _ = batched(dst, 3)
    b = src.shape[0]
    if weights is not None:
        check_tensor(weights, "weights", dtypes=FLOAT_DTYPES)
        check_same(src, "src", weights=weights)
        if weights.dim() == 1:
            check_tensor(weights, "weights", shape=(n,))
            weights = weights.expand(b, n)
        else:
            check_tensor(weights, "weights", shape=(b, n))
        if check_values:
            check_tensor(weights, "weights", finite=True)
            if weights.numel() and bool((weights < 0).any()):
                raise ValueError(f"weights: expected values >= 0, got min {weights.min().item():g}")
        weights = weights.contiguous()
    return src.contiguous(), dst.contiguous(), weights, squeeze


def _make_apply_core():
    """``_ProcrustesCore.apply(src, dst, None)`` without the Python layer of
    ``torch.autograd.Function.apply``: the same C entry point (``torch._C._FunctionBase.apply``) and
    the same unwrapping of dead functorch wrappers, about 8 us less a call (~3% of a batch-8 forward
    + backward). Under functorch transforms (vmap, grad, ...) it defers to the public ``apply``, and
    so it does where this torch lacks any of those entry points."""
    try:
        from torch._C._functorch import unwrap_if_dead

        transforms_active = torch._C._are_functorch_transforms_active
        c_apply = torch._C._FunctionBase.__dict__["apply"].__get__(None, _ProcrustesCore)
    except (ImportError, AttributeError, KeyError, TypeError):
        return lambda src, dst: _ProcrustesCore.apply(src, dst, None)

    def apply_core(src, dst):
        if transforms_active():
            return _ProcrustesCore.apply(src, dst, None)
        return c_apply(unwrap_if_dead(src), unwrap_if_dead(dst), None)

    return apply_core


# shape (0,) tells the kernel "uniform weights" / "gradient not needed"
_EMPTY = {dt: torch.empty(0, dtype=dt).numpy() for dt in FLOAT_DTYPES}


def _np(t: torch.Tensor | None, dtype: torch.dtype):
    if t is None:
        return _EMPTY[dtype]
    return t.numpy(force=True) if t.requires_grad else t.numpy()


class _ProcrustesCore(torch.autograd.Function):
    """C++ forward and backward on CPU tensors (no copies: ``tensor.numpy()`` shares memory).

    The outputs and the kernel's per-item state (``aux``) are allocated as numpy arrays and wrapped
    with ``torch.from_numpy``, which costs a third of ``torch.empty`` + ``.numpy()``: at batch 8 the
    Python glue is a large part of the op's time. ``aux`` is ours alone, so it is kept on ``ctx``
    as an array; src, dst and weights go through ``save_for_backward`` (in-place checks, hooks).
    """

    @staticmethod
    def forward(ctx, src, dst, weights):
        dt = src.dtype
        b, np_dt = src.shape[0], _EMPTY[dt].dtype
        rot = np.empty((b, 3, 3), np_dt)
        aux = np.empty((b, _AUX), np.float64)
        arrays = (_np(src, dt), _np(dst, dt), _np(weights, dt))
        _core.procrustes_forward(*arrays, rot, aux)
        ctx.save_for_backward(src, dst, weights)
        # The numpy views share the tensors' memory, so the backward reuses them (about 6 us less);
        # it still unpacks saved_tensors, whose version check refuses inputs modified in place.
        ctx.arrays = arrays
        ctx.aux = aux
        return torch.from_numpy(rot)

    @staticmethod
    def backward(ctx, grad_rot):
        src, dst, weights = ctx.saved_tensors
        dt = src.dtype
        empty = _EMPTY[dt]
        np_dt = empty.dtype
        need_src, need_dst, need_w = ctx.needs_input_grad
        grads = (
            np.empty(src.shape, np_dt) if need_src else None,
            np.empty(dst.shape, np_dt) if need_dst else None,
            np.empty(weights.shape, np_dt) if need_w and weights is not None else None,
        )
        _core.procrustes_backward(
            *ctx.arrays,
            ctx.aux,
            _np(grad_rot.contiguous(), dt),
            *(empty if g is None else g for g in grads),
        )
        return tuple(None if g is None else torch.from_numpy(g) for g in grads)


_apply_core = _make_apply_core()


class _ProcrustesTorch:
    """The same computation in PyTorch (any device): autograd through the centred covariance, the
    analytic backward of :class:`_SpecialPolar` for the 3x3 SVD."""

    @staticmethod
    def apply(src, dst, weights):
        w = torch.ones(src.shape[:2], dtype=src.dtype, device=src.device) if weights is None else weights
        total = w.sum(1)
        safe_total = torch.where(total > 0, total, torch.ones_like(total))[:, None, None]
        wc = w.unsqueeze(-1)
        # relative to the first point, as in the C++ kernel: accurate far from the origin, and
        # exactly M = 0 for coincident points
        src = src - src[:, :1]
        dst = dst - dst[:, :1]
        x = src - (wc * src).sum(1, keepdim=True) / safe_total
        y = dst - (wc * dst).sum(1, keepdim=True) / safe_total
        return _SpecialPolar.apply((wc * y).mT @ x)


class _SpecialPolar(torch.autograd.Function):
    """R = U diag(1, 1, det(U V^T)) V^T for M = U S V^T (B, 3, 3), in float64, with the backward of
    :func:`procrustes`; zero matrices (s_1 = 0) get R = I and a zero gradient."""

    @staticmethod
    def forward(ctx, m):
        u, s, vh = torch.linalg.svd(m.double())
        d = torch.sign(torch.linalg.det(u) * torch.linalg.det(vh))
        u = torch.cat([u[..., :2], u[..., 2:] * d[:, None, None]], -1)
        s = torch.cat([s[:, :2], s[:, 2:] * d[:, None]], -1)
        degenerate = ~(s[:, 0] > 0)
        eye = torch.eye(3, dtype=torch.float64, device=m.device).expand_as(u)
        rot = torch.where(degenerate[:, None, None], eye, u @ vh)
        ctx.save_for_backward(rot, vh.mT, s, degenerate)
        ctx.dtype = m.dtype
        return rot.to(m.dtype)

    @staticmethod
    def backward(ctx, grad_rot):
        rot, v, s, degenerate = ctx.saved_tensors
        # dL/dM = R V K V^T, K_ij = (B_ij - B_ji) / max(s'_i + s'_j, DAMPING s'_1), B = V^T R^T G V
        b = v.mT @ rot.mT @ grad_rot.double() @ v
        denom = torch.maximum(s[:, :, None] + s[:, None, :], DAMPING * s[:, :1, None])
        # the numerator's diagonal is 0; a denominator of 1 there avoids 0/0 when s = 0
        denom = torch.where(torch.eye(3, dtype=torch.bool, device=s.device), torch.ones_like(denom), denom)
        gm = rot @ v @ ((b - b.mT) / denom) @ v.mT
        gm = torch.where(degenerate[:, None, None], torch.zeros_like(gm), gm)
        return gm.to(ctx.dtype)


def _special_polar(m: torch.Tensor) -> torch.Tensor:
    """Nearest rotation to each (B, 3, 3) matrix, with the finite backward (see :class:`_SpecialPolar`)."""
    return _SpecialPolar.apply(m)
