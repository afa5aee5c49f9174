"""Mesh graphs: edges, adjacency, the normalised Laplacian and its Chebyshev scaling (see :mod:`.laplacian`)."""

from pymeshpose.graph.laplacian import adjacency, laplacian, largest_eigenvalue, mesh_edges, scaled_laplacian

__all__ = ["mesh_edges", "adjacency", "laplacian", "scaled_laplacian", "largest_eigenvalue"]
