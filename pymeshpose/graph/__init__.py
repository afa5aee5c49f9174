"""Mesh graphs: edges, the normalised Laplacian and its Chebyshev scaling (see :mod:`.laplacian`)."""

from pymeshpose.graph.laplacian import largest_eigenvalue, laplacian, mesh_edges, scaled_laplacian

__all__ = ["mesh_edges", "laplacian", "scaled_laplacian", "largest_eigenvalue"]
