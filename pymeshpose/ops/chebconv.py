r"""Chebyshev graph convolution (Defferrard et al., 2016), the layer of the GraphCNN.

For features x on the vertices of a graph with the scaled Laplacian L~ (see :mod:`pymeshpose.graph`):

    y = sum_{k<K} T_k W_k + b,   T_0 = x,   T_1 = L~ x,   T_k = 2 L~ T_{k-1} - T_{k-2}

i.e. y = sum_k T_k(L~) x W_k with the Chebyshev polynomials T_k, a K-hop filter.
"""

from __future__ import annotations

import torch

from pymeshpose import _core
from pymeshpose._checks import check_same, check_tensor
from pymeshpose.graph.laplacian import csr_arrays
from pymeshpose.ops.sparse_mm import check_sparse_operand


def _np(t: torch.Tensor):
    return t.detach().numpy()


def _output_space(k: int, fin: int, fout: int) -> bool:
    """Whether the C++ kernels sum in output space (cheb_conv_output_space in cpp/graph/chebconv.hpp)."""
    return k > 1 and fout < fin


def _forward_cpu(indptr, indices, values, x, weight, bias):
    """The C++ forward: returns Z = [T_1 x | ... | T_{K-1} x] (B, V, K-1, F_in), or None in the
    output-space form (F_out < F_in), and y (B, V, F_out)."""
    b, v, fin = x.shape
    k, _, fout = weight.shape
    output_space = _output_space(k, fin, fout)
    z = x.new_empty(0) if output_space else torch.empty((b, v, k - 1, fin), dtype=x.dtype)
    y = torch.empty((b, v, fout), dtype=x.dtype)
    bias_arr = bias if bias is not None else x.new_empty(0)
    _core.cheb_conv_forward(_np(indptr), _np(indices), _np(values), _np(x), _np(weight), _np(bias_arr), _np(z), _np(y))
    return None if output_space else z, y


class _ChebConv(torch.autograd.Function):
    @staticmethod
    def forward(ctx, indptr, indices, values, x, weight, bias):
        z, y = _forward_cpu(indptr, indices, values, x, weight, bias)
        # grad_W = [x | Z]^T grad_y needs x and Z = [T_1 | ... | T_{K-1}] (K-1 times the size of x); keeping
        # Z saves redoing the recursion in the backward pass. Both are kept only when W needs a gradient.
        # In the output-space form (F_out < F_in) z is None: grad_W = x^T [S] needs x only.
        need_w = ctx.needs_input_grad[4]
        ctx.save_for_backward(indptr, indices, values, weight, x if need_w else None, z if need_w else None)
        ctx.x_shape = x.shape
        return y

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_y):
        indptr, indices, values, weight, x, z = ctx.saved_tensors
        need_x, need_w, need_b = ctx.needs_input_grad[3:6]
        empty = grad_y.new_empty(0)
        grad_x = torch.empty(ctx.x_shape, dtype=grad_y.dtype) if need_x else empty
        grad_w = torch.empty_like(weight) if need_w else empty
        grad_b = grad_y.new_empty(weight.shape[2]) if need_b else empty
        _core.cheb_conv_backward(
            _np(indptr),
            _np(indices),
            _np(values),
            _np(x if x is not None else empty),
            _np(z if z is not None else empty),
            _np(weight),
            _np(grad_y.contiguous()),
            _np(grad_x),
            _np(grad_w),
            _np(grad_b),
        )
        return None, None, None, grad_x if need_x else None, grad_w if need_w else None, grad_b if need_b else None


def _cheb_conv_trusted(indptr, indices, values, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None):
    """Forward-only :func:`cheb_conv` on CPU for callers whose operands are valid by construction.

    For a model's own inference (no autograd): x (B, V, F_in) contiguous, the CSR arrays of L~, weight
    and bias of x's dtype. It skips the Python checks of shapes and dtypes and the sparse-tensor
    wrapping; the C++ kernel still validates sizes, indices and finite values.
    """
    return _forward_cpu(indptr, indices, values, x, weight, bias)[1]


def _cheb_conv_torch(x: torch.Tensor, lap: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None):
    """The pure-PyTorch path (any device, autograd through torch ops), x (B, V, F_in) -> (B, V, F_out).

    Features are folded to (V, B*F_in) so that each T_k is one ``torch.sparse`` product on the shared
    graph; the T_k are stacked to (B*V, K*F_in) for one dense product with W. When F_out < F_in it
    works in output space as the C++ kernel does: Q = x [W_0 | ... | W_{K-1}] in one product, folded
    to (V, B*F_out) per k, and Clenshaw's recurrence b_k = Q_k + 2 L~ b_{k+1} - b_{k+2},
    y = Q_0 + L~ b_1 - b_2, so that the sparse products are F_out wide.
    """
    b, v, fin = x.shape
    k, _, fout = weight.shape
    lap = lap.detach()
    if _output_space(k, fin, fout):
        q = x.reshape(b * v, fin) @ weight.permute(1, 0, 2).reshape(fin, k * fout)
        q = q.reshape(b, v, k, fout).permute(2, 1, 0, 3).reshape(k, v, b * fout)  # q[j] = Q_j, (V, B*F_out)
        b1, b2 = q[k - 1], None  # b_{j+1}, b_{j+2}
        for j in range(k - 2, 0, -1):
            b1, b2 = torch.sparse.addmm(q[j] if b2 is None else q[j] - b2, lap, b1, alpha=2.0), b1
        y = torch.sparse.addmm(q[0] if b2 is None else q[0] - b2, lap, b1)
        y = y.reshape(v, b, fout).transpose(0, 1)
        return (y if bias is None else y + bias).contiguous()
    t = [x.permute(1, 0, 2).reshape(v, b * fin)]
    if k > 1:
        t.append(torch.sparse.mm(lap, t[0]))
    for _ in range(2, k):
        t.append(torch.sparse.addmm(t[-2], lap, t[-1], beta=-1.0, alpha=2.0))
    z = torch.stack(t).reshape(k, v, b, fin).permute(2, 1, 0, 3).reshape(b * v, k * fin)
    w = weight.reshape(k * fin, fout)
    y = z @ w if bias is None else torch.addmm(bias, z, w)
    return y.reshape(b, v, fout)


def cheb_conv(
    x: torch.Tensor, lap: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None
) -> torch.Tensor:
    r"""Chebyshev graph convolution y = sum_{k<K} T_k(L~) x W_k + b (module docstring).

    CPU tensors run the C++ kernel: the recursion threads over the B*V rows, T_1 .. T_{K-1} are stacked
    into Z (B*V, (K-1)*F_in) and y = [x | Z] W.reshape(K*F_in, F_out) is one dense product (row blocks
    per thread; its T_0 block is read from x, not copied).
    float32 uses AVX2/FMA kernels where the CPU has them (chosen at run time), Eigen otherwise.
    The backward pass is C++ too: grad_W = [x | Z]^T grad_y from x and the Z = [T_1 | ... | T_{K-1}]
    kept by the forward pass (memory: K-1 times that of x, e.g. 105 MB for B=8, V=10242, K=6, F_in=64
    in float32, instead of redoing the recursion; kept only when ``weight`` needs a gradient),
    grad_b = sum grad_y, and grad_x by the transposed recursion with L~^T (L~ need not be symmetric).
    When F_out < F_in (e.g. a last layer to 3D coordinates) the kernel works in output space, so
    that its sparse products are F_out wide instead of F_in: Q = x [W_0 | ... | W_{K-1}] is one dense
    product and y = sum_k T_k(L~) Q_k is summed by Clenshaw's recurrence; the backward pass recurses
    on grad_y (S_k = T_k(L~^T) grad_y), grad_x = [S] W^T, grad_W_k = x^T S_k, and only x is kept for it.
    For B > 1 these recursions fold the batch into each vertex's row (B*F_out numbers, vectorised).
    The dense flops are the same either way.
    Other devices run the equivalent pure-PyTorch ops (``torch.sparse.mm`` on features folded to
    (V, B*F_in), or to (V, B*F_out) in the output-space form, and one matmul). Double backward is not
    supported on the CPU path.

    Args:
        x: (B, V, F_in) or (V, F_in) float32 or float64 vertex features (not checked for NaN: that would
            cost a pass over x every call).
        lap: (V, V) ``torch.sparse_csr_tensor`` (a sparse COO one is converted on every call), the scaled Laplacian
            L~ of :func:`pymeshpose.graph.scaled_laplacian` or any other CSR matrix, dtype and device of
            ``x``. Its values are constants: no gradient flows to them.
        weight: (K, F_in, F_out), K >= 1 Chebyshev terms, dtype and device of ``x``.
        bias: (F_out,) or None, dtype and device of ``x``.

    Returns:
        (B, V, F_out), or (V, F_out) for a 2-D ``x``, dtype and device of ``x``. B = 0 gives an empty
        result.

    Raises:
        TypeError: a non-tensor, a non-float dtype, a dtype that differs from that of ``x``, or a
            ``lap`` that is not sparse CSR/COO.
        ValueError: a wrong shape (``lap`` not square, its size not V, ``weight`` not (K, F_in, F_out)
            with K >= 1, ``bias`` not (F_out,)), different devices, or NaN/inf in ``lap``, ``weight``
            or ``bias`` (checked on CPU tensors only: elsewhere the check would synchronise).
    """
    lap, squeeze = check_sparse_operand(lap, "lap", x, "x")
    if lap.shape[0] != lap.shape[1]:
        raise ValueError(f"lap: expected a square matrix of shape (V, V), got {tuple(lap.shape)}")
    check_tensor(weight, "weight", shape=("K", x.shape[-1], "F_out"))
    if weight.shape[0] < 1:
        raise ValueError(f"weight: expected shape (K, F_in, F_out) with K >= 1, got {tuple(weight.shape)}")
    if bias is not None:
        check_tensor(bias, "bias", shape=(weight.shape[2],))
    check_same(x, "x", weight=weight, bias=bias)
    xb = x.unsqueeze(0) if squeeze else x
    if x.device.type == "cpu":
        # the C++ forward checks that lap, weight and bias are finite (ValueError naming them)
        indptr, indices, values = csr_arrays(lap, "lap")
        y = _ChebConv.apply(
            indptr, indices, values, xb.contiguous(), weight.contiguous(), None if bias is None else bias.contiguous()
        )
    else:
        y = _cheb_conv_torch(xb, lap, weight, bias)
    return y.squeeze(0) if squeeze else y
