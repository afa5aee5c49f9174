"""Neural-network layers (torch.nn.Module) built on :mod:`pymeshpose.ops`."""

from pymeshpose.nn.chebconv import ChebConv  # noqa: F401
