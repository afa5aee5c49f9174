"""Differentiable operators backed by the C++ core on the CPU, pure PyTorch elsewhere."""

from pymeshpose.ops.chebconv import cheb_conv  # noqa: F401
from pymeshpose.ops.procrustes import procrustes  # noqa: F401
from pymeshpose.ops.sparse_mm import sparse_mm  # noqa: F401
