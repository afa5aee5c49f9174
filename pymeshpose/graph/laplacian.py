r"""The graph of a triangle mesh and its (Chebyshev-scaled) normalised Laplacian.

Conventions, for a mesh with V vertices:

    W_ij = 1 if vertices i != j share an edge of a face, else 0;   D = diag(sum_j W_ij)
    L  = I - D^{-1/2} W D^{-1/2}
    L~ = 2 L / lambda_max - I
    T_0 = x,  T_1 = L~ x,  T_k = 2 L~ T_{k-1} - T_{k-2}

An isolated vertex (D_ii = 0) has a zero row and column in D^{-1/2} W D^{-1/2}, so L_ii = 1 there
(as in PyTorch Geometric). The spectrum of L lies in [0, 2], so lambda_max <= 2, and lambda_max >= 1
whenever V >= 1 (the diagonal of L is all ones); L~ then has its spectrum in [-1, 1].

The matrices are returned as ``torch.sparse_csr_tensor`` with sorted column indices and the diagonal
always stored (nnz = 2E + V), the layout :func:`pymeshpose.ops.cheb_conv` takes; any CSR matrix a user
builds works there too.
"""

from __future__ import annotations

import math
import numbers
import warnings

import numpy as np
import torch

from pymeshpose import _core
from pymeshpose._checks import FLOAT_DTYPES, as_sparse_csr, check_memory, check_tensor

INDEX_DTYPES = (torch.int32, torch.int64)


def _check_num_vertices(num_vertices) -> int:
    if isinstance(num_vertices, bool) or not isinstance(num_vertices, (int, np.integer)) or num_vertices < 0:
        raise ValueError(f"num_vertices: expected an integer >= 0, got {num_vertices!r}")
    return int(num_vertices)


def _check_dtype(dtype) -> torch.dtype:
    if dtype not in FLOAT_DTYPES:
        raise TypeError(f"dtype: expected torch.float32 or torch.float64, got {dtype!r}")
    return dtype


def _faces_tensor(faces) -> torch.Tensor:
    if isinstance(faces, np.ndarray):
        if faces.dtype not in (np.int32, np.int64):
            raise TypeError(f"faces: expected dtype int32 or int64, got {faces.dtype}")
        faces = torch.from_numpy(np.ascontiguousarray(faces))
    check_tensor(faces, "faces", shape=("F", 3), dtypes=INDEX_DTYPES)
    return faces


def _csr(indptr, indices, values, size, device) -> torch.Tensor:
    # The matrix is valid by construction; torch's "sparse CSR is beta" notice is noise to our users.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*[Ss]parse CSR tensor support is in beta.*")
        lap = torch.sparse_csr_tensor(indptr, indices, values, size=size, check_invariants=False)
    return lap.to(device)


def mesh_edges(faces, num_vertices: int | None = None) -> torch.Tensor:
    """The unique undirected edges of a triangle mesh.

    Args:
        faces: (F, 3) int64 or int32 vertex indices of the triangles (torch tensor or numpy array).
            A degenerate face's repeated corner makes no edge (the graph has no self-loops).
        num_vertices: V; every index must lie in [0, V). None: V = faces.max() + 1 (0 without faces).

    Returns:
        (E, 2) int64 edges (i, j) with i < j, sorted lexicographically, on the device of ``faces``
        (CPU for a numpy array).

    Raises:
        TypeError: ``faces`` is not an integer tensor or array.
        ValueError: ``faces`` is not (F, 3), holds a negative index or one >= ``num_vertices``.
    """
    faces = _faces_tensor(faces)
    device = faces.device
    f = faces.detach().to("cpu", torch.int64).contiguous()
    if num_vertices is None:
        if f.numel() and int(f.min()) < 0:
            raise ValueError(f"faces: expected vertex indices >= 0, got {int(f.min())}")
        num_vertices = int(f.max()) + 1 if f.numel() else 0
    num_vertices = _check_num_vertices(num_vertices)
    out = torch.empty((3 * f.shape[0], 2), dtype=torch.int64)
    count = _core.mesh_edges(f.numpy(), num_vertices, out.numpy())
    return out[:count].clone().to(device)


def _laplacian_csr(edges: torch.Tensor, num_vertices: int, scale: float, shift: float, dtype: torch.dtype):
    nnz = 2 * edges.shape[0] + num_vertices
    # the CSR arrays, and the core's five per-vertex work arrays
    itemsize = torch.empty(0, dtype=dtype).element_size()
    check_memory(
        (num_vertices + 1) * 8 + nnz * (8 + itemsize) + 40 * num_vertices,
        "num_vertices",
        f"a Laplacian of {num_vertices} vertices",
    )
    indptr = torch.empty(num_vertices + 1, dtype=torch.int64)
    indices = torch.empty(nnz, dtype=torch.int64)
    values = torch.empty(nnz, dtype=dtype)
    _core.laplacian_csr(edges.numpy(), num_vertices, scale, shift, indptr.numpy(), indices.numpy(), values.numpy())
    return indptr, indices, values


def _checked_graph(faces, num_vertices, dtype):
    """(V, dtype, faces tensor, (E, 2) CPU edges) from checked arguments of a mesh-graph matrix."""
    num_vertices = _check_num_vertices(num_vertices)
    dtype = _check_dtype(dtype)
    faces = _faces_tensor(faces)
    return num_vertices, dtype, faces, mesh_edges(faces.cpu(), num_vertices)


def adjacency(faces, num_vertices: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The adjacency matrix W of a triangle mesh's graph: W_ij = 1 for each edge of a face, else 0.

    The W of :func:`laplacian`'s L = I - D^{-1/2} W D^{-1/2}, for users who build their own graph
    operators (e.g. the unnormalised L = D - W, or a random-walk Laplacian) to pass to
    :func:`pymeshpose.ops.cheb_conv` or :func:`pymeshpose.ops.sparse_mm`.

    Args:
        faces: (F, 3) int64 or int32 vertex indices in [0, V) (torch tensor or numpy array).
        num_vertices: V, the number of vertices (vertices in no face have empty rows).
        dtype: torch.float32 or torch.float64, the dtype of the values.

    Returns:
        (V, V) ``torch.sparse_csr_tensor`` of ``dtype`` on the device of ``faces``: symmetric, sorted
        columns, no diagonal (a degenerate face adds no self-loop), 2 E stored ones for the E unique
        undirected edges of :func:`mesh_edges`.

    Raises:
        TypeError: ``faces`` is not integer, ``dtype`` is not a float dtype.
        ValueError: ``faces`` is not (F, 3) or holds an index outside [0, ``num_vertices``); the
            matrix would need more than the machine's memory.
    """
    num_vertices, dtype, faces, edges = _checked_graph(faces, num_vertices, dtype)
    edges = edges.numpy()
    nnz = 2 * edges.shape[0]
    itemsize = torch.empty(0, dtype=dtype).element_size()
    check_memory(
        (num_vertices + 1) * 8 + nnz * (8 + 8 + itemsize),
        "num_vertices",
        f"an adjacency matrix of {num_vertices} vertices",
    )
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    order = np.lexsort((cols, rows))
    indptr = np.zeros(num_vertices + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=num_vertices), out=indptr[1:])
    return _csr(
        torch.from_numpy(indptr),
        torch.from_numpy(np.ascontiguousarray(cols[order])),
        torch.ones(nnz, dtype=dtype),
        (num_vertices, num_vertices),
        faces.device,
    )


def laplacian(faces, num_vertices: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The normalised graph Laplacian L = I - D^{-1/2} W D^{-1/2} of a triangle mesh (module docstring).

    Args:
        faces: (F, 3) int64 or int32 vertex indices in [0, V) (torch tensor or numpy array).
        num_vertices: V, the number of vertices (vertices in no face are isolated: L_ii = 1).
        dtype: torch.float32 or torch.float64, the dtype of the values.

    Returns:
        (V, V) ``torch.sparse_csr_tensor`` of ``dtype`` on the device of ``faces``: symmetric, sorted
        columns, diagonal stored.

    Raises:
        TypeError: ``faces`` is not integer, ``dtype`` is not a float dtype.
        ValueError: ``faces`` is not (F, 3) or holds an index outside [0, ``num_vertices``); the
            matrix would need more than the machine's memory.
    """
    num_vertices, dtype, faces, edges = _checked_graph(faces, num_vertices, dtype)
    indptr, indices, values = _laplacian_csr(edges, num_vertices, 1.0, 0.0, dtype)
    return _csr(indptr, indices, values, (num_vertices, num_vertices), faces.device)


def scaled_laplacian(
    faces, num_vertices: int, lambda_max: float | None = None, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    r"""The Chebyshev-scaled Laplacian L~ = 2 L / lambda_max - I of a triangle mesh.

    With L = I - D^{-1/2} W D^{-1/2} (module docstring), the matrix that
    :func:`pymeshpose.ops.cheb_conv` takes in T_k = 2 L~ T_{k-1} - T_{k-2}.

    Args:
        faces: (F, 3) int64 or int32 vertex indices in [0, V) (torch tensor or numpy array).
        num_vertices: V, the number of vertices (vertices in no face are isolated).
        lambda_max: the largest eigenvalue of L to scale by, a finite number > 0. None: computed by
            :func:`largest_eigenvalue` (Lanczos, float64, relative residual 1e-8); 2.0 is the common
            cheap upper bound (then the spectrum of L~ lies in [-1, lambda_max(L) - 1]).
        dtype: torch.float32 or torch.float64, the dtype of the values.

    Returns:
        (V, V) ``torch.sparse_csr_tensor`` of ``dtype`` on the device of ``faces``: symmetric, sorted
        columns, diagonal stored (2 / lambda_max - 1 on it).

    Raises:
        TypeError: ``faces`` is not integer, ``dtype`` is not a float dtype.
        ValueError: ``faces`` is not (F, 3) or holds an index outside [0, ``num_vertices``);
            ``lambda_max`` is not a finite number > 0 (or so small that 2 / lambda_max overflows ``dtype``);
            the matrix would need more than the machine's memory.
    """
    num_vertices = _check_num_vertices(num_vertices)
    dtype = _check_dtype(dtype)
    if lambda_max is not None:
        if isinstance(lambda_max, bool) or not isinstance(lambda_max, (int, float, np.floating, np.integer)):
            raise TypeError(f"lambda_max: expected a float or None, got {type(lambda_max).__name__}")
        if not (math.isfinite(lambda_max) and lambda_max > 0):
            raise ValueError(f"lambda_max: expected a finite number > 0, got {lambda_max!r}")
        # 2 / lambda_max must be a finite number of the matrix's dtype (1e-39 passes the test above and
        # would fill a float32 matrix with inf)
        if 2.0 / float(lambda_max) > torch.finfo(dtype).max:
            raise ValueError(
                "lambda_max: expected a number for which 2 / lambda_max is finite in "
                f"{str(dtype).replace('torch.', '')} "
                f"(>= {2.0 / torch.finfo(dtype).max:.3g}), got {lambda_max!r}"
            )
    faces = _faces_tensor(faces)
    edges = mesh_edges(faces.cpu(), num_vertices)
    if lambda_max is None:
        if num_vertices == 0:
            lambda_max = 2.0
        else:
            lap = _laplacian_csr(edges, num_vertices, 1.0, 0.0, torch.float64)
            lambda_max = _core.csr_largest_eigenvalue(*(t.numpy() for t in lap), 1e-8, 1000)
    indptr, indices, values = _laplacian_csr(edges, num_vertices, 2.0 / float(lambda_max), -1.0, dtype)
    return _csr(indptr, indices, values, (num_vertices, num_vertices), faces.device)


def largest_eigenvalue(lap: torch.Tensor, tol: float = 1e-8, max_iter: int = 1000) -> float:
    """The largest eigenvalue of a symmetric sparse matrix, e.g. a Laplacian, by Lanczos.

    Lanczos in float64 from a fixed start vector (the result is reproducible), without
    reorthogonalisation: O(V) memory, O(nnz) per step; lost orthogonality only duplicates converged
    Ritz values, it does not move the largest one. It stops at the first step j whose top Ritz value
    theta has the residual bound |beta_j s_j| <= tol * max(1, |theta|), or after ``max_iter`` steps.
    theta <= lambda_max, and lambda_max - theta <= that residual (measured on an icosphere with 10242
    vertices: error 1e-14 at tol=1e-8, in about 400 steps). Symmetry is assumed, not checked (a
    non-symmetric matrix gives a meaningless number).

    Args:
        lap: (V, V) ``torch.sparse_csr_tensor`` (or COO, converted), float32 or float64, V >= 1.
        tol: relative residual tolerance, > 0.
        max_iter: the most Lanczos steps, >= 1.

    Returns:
        The largest eigenvalue as a Python float.

    Raises:
        TypeError: ``lap`` is not a sparse float tensor.
        ValueError: ``lap`` is not square or is empty; ``tol`` or ``max_iter`` out of range.
    """
    indptr, indices, values = csr_arrays(lap, "lap")
    if lap.shape[0] != lap.shape[1] or lap.shape[0] == 0:
        raise ValueError(f"lap: expected a square matrix of shape (V, V) with V >= 1, got {tuple(lap.shape)}")
    # numpy scalars too (np.float32, np.int64): numbers.Real / numbers.Integral
    if isinstance(tol, bool) or not (isinstance(tol, numbers.Real) and math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol: expected a finite number > 0, got {tol!r}")
    if isinstance(max_iter, (bool, np.bool_)) or not isinstance(max_iter, numbers.Integral) or max_iter < 1:
        raise ValueError(f"max_iter: expected an integer >= 1, got {max_iter!r}")
    tol, max_iter = float(tol), int(max_iter)
    return _core.csr_largest_eigenvalue(indptr.numpy(), indices.numpy(), values.numpy(), tol, max_iter)


def csr_arrays(a: torch.Tensor, name: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The CSR arrays (indptr, indices int64, values) of a 2-D sparse CSR (or COO) float matrix, on the CPU.

    Raises TypeError naming ``name`` for a dense, non-2-D-sparse or non-float matrix, ValueError for
    crow_indices whose length is not rows + 1.
    """
    a = as_sparse_csr(a, name)
    if a.dtype not in FLOAT_DTYPES:
        raise TypeError(f"{name}: expected dtype float32 or float64, got {str(a.dtype).replace('torch.', '')}")
    crow = a.crow_indices().to("cpu", torch.int64).contiguous()
    # a tensor built with check_invariants=False can disagree with its own shape
    if crow.numel() != a.shape[0] + 1:
        raise ValueError(f"{name}: expected crow_indices of length {a.shape[0] + 1} (rows + 1), got {crow.numel()}")
    return crow, a.col_indices().to("cpu", torch.int64).contiguous(), a.values().detach().cpu().contiguous()
