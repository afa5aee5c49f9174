"""The Chebyshev graph convolution layer (parameters around :func:`pymeshpose.ops.cheb_conv`)."""

from __future__ import annotations

import math

import torch
from torch import nn

from pymeshpose.ops.chebconv import cheb_conv


class ChebConv(nn.Module):
    r"""Chebyshev graph convolution: y = sum_{k<K} T_k(L~) x W_k + b.

    T_0 = x, T_1 = L~ x, T_k = 2 L~ T_{k-1} - T_{k-2} with the scaled Laplacian L~ of
    :func:`pymeshpose.graph.scaled_laplacian` (formulas there): a filter over the K-hop neighbourhood.

    Initialisation: each W_k is Glorot (Xavier) uniform, U(-a, a) with a = sqrt(6 / (in + out)) (as
    PyTorch Geometric's ChebConv); b = 0.

    Args:
        in_channels: F_in, >= 1.
        out_channels: F_out, >= 1.
        K: number of Chebyshev terms, >= 1 (K = 1 is a per-vertex linear layer).
        bias: whether to learn b.

    Shape:
        x: (B, V, F_in) or (V, F_in) float; lap: (V, V) ``torch.sparse_csr_tensor``, same dtype and
        device; output: (B, V, F_out) or (V, F_out).
    """

    def __init__(self, in_channels: int, out_channels: int, K: int, bias: bool = True) -> None:
        super().__init__()
        for name, value in (("in_channels", in_channels), ("out_channels", out_channels), ("K", K)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.K = K
        self.weight = nn.Parameter(torch.empty(K, in_channels, out_channels))
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = math.sqrt(6.0 / (self.in_channels + self.out_channels))
        nn.init.uniform_(self.weight, -bound, bound)
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    def forward(self, x: torch.Tensor, lap: torch.Tensor) -> torch.Tensor:
        return cheb_conv(x, lap, self.weight, self.bias)

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}, K={self.K}, bias={self.bias is not None}"
