"""Sparse (CSR) matrix times batched dense features, e.g. mesh up- and down-sampling."""

from __future__ import annotations

import torch

from pymeshpose import _core
from pymeshpose._checks import as_sparse_csr, check_same, check_tensor
from pymeshpose.graph.laplacian import csr_arrays


def check_sparse_operand(a, name: str, x: torch.Tensor, x_name: str) -> tuple[torch.Tensor, bool]:
    """Validates a 2-D sparse float matrix ``a`` whose columns multiply the vertex axis -2 of ``x``.

    Returns ``a`` as CSR and whether ``x`` was unbatched (2-D). Raises TypeError/ValueError naming the
    argument, the expected and the actual value. The values of ``a`` are not looked at here: on the
    CPU the C++ kernels check that they are finite (``check_csr``, one vectorised pass, where
    ``torch.isfinite(...).all()`` cost ~40 us a call); on other devices the check is skipped, as it
    would synchronise with the device.
    """
    check_tensor(x, x_name, dtypes=(torch.float32, torch.float64))
    if x.dim() not in (2, 3):
        raise ValueError(f"{x_name}: expected shape (B, N, F) or (N, F), got {tuple(x.shape)}")
    a = as_sparse_csr(a, name)
    check_same(x, x_name, **{name: a})
    if a.shape[1] != x.shape[-2]:
        raise ValueError(
            f"{x_name}: expected {a.shape[1]} rows on axis -2 (the columns of {name}, shape {tuple(a.shape)}), "
            f"got shape {tuple(x.shape)}"
        )
    return a, x.dim() == 2


class _SparseMM(torch.autograd.Function):
    @staticmethod
    def forward(ctx, indptr, indices, values, rows, x):
        out = torch.empty((x.shape[0], rows, x.shape[2]), dtype=x.dtype)
        _core.sparse_mm_forward(indptr.numpy(), indices.numpy(), values.numpy(), x.detach().numpy(), out.numpy())
        ctx.save_for_backward(indptr, indices, values)
        ctx.x_shape = x.shape
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        indptr, indices, values = ctx.saved_tensors
        grad_x = None
        if ctx.needs_input_grad[4]:
            grad_x = torch.empty(ctx.x_shape, dtype=grad_out.dtype)
            _core.sparse_mm_backward(
                indptr.numpy(), indices.numpy(), values.numpy(), grad_out.contiguous().numpy(), grad_x.numpy()
            )
        return None, None, None, None, grad_x


def _sparse_mm_trusted(indptr, indices, values, rows: int, x: torch.Tensor) -> torch.Tensor:
    """Forward-only :func:`sparse_mm` on CPU for callers whose operands are valid by construction
    (a model's own constant matrices, no autograd): x (B, N, F) contiguous, the CSR arrays of A
    (rows x N) in x's dtype. Skips the Python checks; the C++ kernel still validates sizes and indices."""
    out = torch.empty((x.shape[0], rows, x.shape[2]), dtype=x.dtype)
    _core.sparse_mm_forward(indptr.numpy(), indices.numpy(), values.numpy(), x.numpy(), out.numpy())
    return out


def _sparse_mm_torch(a: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """The pure-PyTorch path (any device): (B, N, F) folded to (N, B*F), one torch.sparse.mm."""
    b, n, f = x.shape
    folded = x.permute(1, 0, 2).reshape(n, b * f)
    out = torch.sparse.mm(a.detach(), folded)
    return out.reshape(a.shape[0], b, f).permute(1, 0, 2)


def sparse_mm(a: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """The product of a sparse matrix with batched dense features: out[b] = A x[b].

    CPU tensors run the C++ kernel (threads over rows and batch items; its gradient A^T grad is a
    second C++ kernel on a transposed copy of A, built per call in O(nnz)); other devices run
    ``torch.sparse.mm`` on features folded to (N, B*F). Both give the same result.

    Args:
        a: (M, N) ``torch.sparse_csr_tensor`` (a sparse COO one is converted), float32 or float64,
            the dtype and device of ``x``, finite values (checked on the CPU). Its values are treated as constants:
            no gradient flows to them.
        x: (B, N, F) or (N, F) float32 or float64 features (not checked for NaN).

    Returns:
        (B, M, F), or (M, F) for a 2-D ``x``, with the dtype and device of ``x``; differentiable in ``x``.

    Raises:
        TypeError: ``a`` is not sparse CSR/COO, or a dtype is not float or differs between the two.
        ValueError: wrong shapes (``x.shape[-2]`` must equal N), different devices, non-finite ``a``.
    """
    a, squeeze = check_sparse_operand(a, "a", x, "x")
    xb = x.unsqueeze(0) if squeeze else x
    if xb.device.type == "cpu":
        indptr, indices, values = csr_arrays(a, "a")
        out = _SparseMM.apply(indptr, indices, values, a.shape[0], xb.contiguous())
    else:
        out = _sparse_mm_torch(a, xb)
    return out.squeeze(0) if squeeze else out
