"""Bad input, fuzzed: every public function that reaches the C++ core, and the core's raw entry points.

Each case draws inputs that are valid, or broken in one or a few ways: shapes (wrong rank, wrong or
zero sizes, huge sizes as expanded views that cost no memory), dtypes, layouts (non-contiguous,
transposed, expanded, offset views, numpy arrays where tensors are expected), NaN/inf, out-of-range
indices, malformed CSR matrices. Every case must end in one of two ways:

* a result, which is checked (against an independent numpy reference or the pure-PyTorch path, or
  by invariants), or
* TypeError / ValueError whose message starts with the name of an argument (the package's rule);
  an input that would need more memory than the machine has may instead give MemoryError or
  torch's allocation RuntimeError (the test child's address space is capped at 4 GiB, so such an
  allocation fails there instead of reaching the OOM killer).

Anything else fails the case (hypothesis then shrinks it); a crash of the interpreter fails the
group's test with the case that caused it. The cases of one group (graph, ops, ...) run in one
child interpreter (tests/reliability/_crashguard.py); the counts per function are printed in the
test summary and given in docs/reliability.md.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import strategies as st

from pymeshpose import _core, geometry, graph, metrics, ops
from pymeshpose import render as rendering
from pymeshpose.geometry import camera as _camera

# pymeshpose.ops re-exports the functions under their modules' names: fetch the modules themselves.
_chebconv = importlib.import_module("pymeshpose.ops.chebconv")
_procrustes = importlib.import_module("pymeshpose.ops.procrustes")
_rotations = importlib.import_module("pymeshpose.geometry.rotations")
_lifting = importlib.import_module("pymeshpose.geometry.lifting")

# Sizes no machine can hold: for scalar size arguments, and (the views' ones, whose element counts
# still fit in int64) for dimensions of expanded views.
HUGE = (2**31, 3_000_000_001, 2**40, 2**62, 2**63 - 1)
HUGE_VIEW = (2**40, 2**50)
F32, F64 = torch.float32, torch.float64
LAYOUTS = ("contiguous", "contiguous", "strided", "transposed", "expanded", "offset")

TARGETS: dict[str, dict] = {}


def target(group: str, name: str):
    def register(case):
        TARGETS.setdefault(group, {})[name] = case
        return case

    return register


class _Rejected:
    def __repr__(self) -> str:
        return "REJECTED"


REJECTED = _Rejected()
_ALLOC = re.compile(r"alloc|not enough memory|out of memory|bad_alloc|size calculation overflowed", re.IGNORECASE)


def call(rec, names, fn, *args, huge: bool = False, **kwargs):
    """``fn(*args, **kwargs)``; returns the result or REJECTED for a documented error.

    A TypeError/ValueError must start with one of ``names`` (the argument it is about); with
    ``huge`` (an input too big for any machine was drawn) an allocation failure is accepted too,
    and a result (possible for an empty input, e.g. (2^40, 0) features) counts as "ok" but is
    returned as REJECTED: the references, in numpy, would loop over the huge dimension.
    """
    try:
        out = fn(*args, **kwargs)
    except (TypeError, ValueError) as e:
        msg = str(e)
        if not any(re.match(re.escape(n) + r"\b", msg) for n in names):
            raise AssertionError(f"{type(e).__name__} names none of {names}: {msg!r}") from e
        rec.outcome(type(e).__name__)
        return REJECTED
    except (MemoryError, RuntimeError) as e:
        if not (huge and (isinstance(e, MemoryError) or _ALLOC.search(str(e)))):
            raise
        rec.outcome("out of memory")
        return REJECTED
    rec.outcome("ok")
    return REJECTED if huge else out


def call_core(rec, fn, *args):
    """A raw ``_core`` entry point: a result, ValueError (a failed check) or pybind's TypeError."""
    try:
        out = fn(*args)
    except ValueError:
        rec.outcome("ValueError")
        return REJECTED
    except TypeError as e:
        assert "incompatible function arguments" in str(e) or "incompatible constructor arguments" in str(e), str(e)
        rec.outcome("TypeError")
        return REJECTED
    rec.outcome("ok")
    return out


def describe(x) -> str:
    if isinstance(x, torch.Tensor):
        if x.layout != torch.strided:
            parts = [f"{x.layout} {tuple(x.shape)} {x.dtype}"]
            if x.layout == torch.sparse_csr:
                parts.append(f"crow={x.crow_indices().tolist()[:12]} col={x.col_indices().tolist()[:12]}")
            return " ".join(parts)
        finite = bool(torch.isfinite(x).all()) if x.is_floating_point() and 0 < x.numel() < 10**6 else None
        return (
            f"tensor{tuple(x.shape)} {x.dtype} stride={x.stride()} contiguous={x.is_contiguous()} "
            f"grad={x.requires_grad} finite={finite}"
        )
    if isinstance(x, np.ndarray):
        return f"ndarray{x.shape} {x.dtype} strides={x.strides} c={x.flags.c_contiguous} w={x.flags.writeable}"
    text = repr(x)
    return text if len(text) < 200 else text[:200] + "..."


def note(rec, **args) -> None:
    for k, v in args.items():
        rec.note(f"  {k} = {describe(v)}")


# ---------------------------------------------------------------- drawing inputs


def rng_of(data) -> np.random.Generator:
    """Starts a case: its random generator for bulk values, and whether it is a valid case.

    A valid case (40 %) draws no defect at all (``defect`` and ``flaw`` return their valid choice),
    so that results are checked often; the others combine defects freely.
    """
    data.valid_case = data.draw(st.integers(0, 99), label="valid case") < 40
    return np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))


def choose(data, label: str, options):
    """One of ``options`` (all valid choices)."""
    return data.draw(st.sampled_from(options), label=label)


def size(data, lo: int, hi: int, label: str) -> int:
    """A size in [lo, hi], uniform (hypothesis' integers favour the bounds: most cases would be empty)."""
    return choose(data, label, range(lo, hi + 1))


def chance(data, label: str, p_percent: int) -> bool:
    return data.draw(st.integers(0, 99), label=label) < p_percent


def defect(data, label: str, options):
    """One of ``options``, where ``options[0]`` is the valid choice and the others are defects."""
    return options[0] if data.valid_case else choose(data, label, options)


def flaw(data, label: str, p_percent: int) -> bool:
    """Whether to put a defect in, with ``p_percent`` % probability (never in a valid case)."""
    return not data.valid_case and chance(data, label, p_percent)


def poison(data, a: np.ndarray, label: str) -> np.ndarray:
    """Sometimes puts one NaN, +-inf or float max into a float array."""
    if a.size == 0 or not np.issubdtype(a.dtype, np.floating):
        return a
    kind = defect(data, f"{label} special", ("none",) * 7 + ("nan", "inf", "-inf", "max"))
    if kind == "none":
        return a
    a = a.copy()
    a.flat[data.draw(st.integers(0, a.size - 1), label=f"{label} special at")] = {
        "nan": np.nan,
        "inf": np.inf,
        "-inf": -np.inf,
        "max": np.finfo(a.dtype).max,
    }[kind]
    return a


def as_tensor(data, a: np.ndarray, label: str, layouts=LAYOUTS) -> torch.Tensor:
    """``a`` as a CPU tensor in a drawn memory layout (the values of an expanded view are a[:1] repeated)."""
    layout = choose(data, f"{label} layout", layouts)
    if layout == "strided" and a.ndim >= 1:
        big = np.zeros(a.shape[:-1] + (2 * a.shape[-1],), a.dtype)
        big[..., ::2] = a
        return torch.from_numpy(big)[..., ::2]
    if layout == "transposed" and a.ndim >= 2:
        return torch.from_numpy(np.ascontiguousarray(np.swapaxes(a, -1, -2))).transpose(-1, -2)
    if layout == "expanded" and a.ndim >= 1 and a.shape[0] >= 1:
        return torch.from_numpy(np.ascontiguousarray(a[:1])).expand(a.shape)
    if layout == "offset":
        flat = np.zeros(a.size + 3, a.dtype)
        flat[3:] = a.ravel()
        return torch.from_numpy(flat)[3:].view(a.shape)
    return torch.from_numpy(np.ascontiguousarray(a))


def as_array(data, a: np.ndarray, label: str) -> np.ndarray:
    """``a`` as a numpy array in a drawn layout: contiguous, strided, transposed, Fortran, read-only."""
    layout = choose(
        data, f"{label} layout", ("contiguous", "contiguous", "strided", "transposed", "fortran", "readonly")
    )
    if layout == "strided" and a.ndim >= 1:
        big = np.zeros(a.shape[:-1] + (2 * a.shape[-1],), a.dtype)
        big[..., ::2] = a
        return big[..., ::2]
    if layout == "transposed" and a.ndim >= 2:
        return np.swapaxes(np.ascontiguousarray(np.swapaxes(a, -1, -2)), -1, -2)
    if layout == "fortran":
        return np.asfortranarray(a)
    if layout == "readonly":
        b = a.copy()
        b.setflags(write=False)
        return b
    return np.ascontiguousarray(a)


def float_dtype(
    data,
    label: str,
    valid=(F64, F32),
    invalid=(torch.float16, torch.int64, torch.bool, torch.complex64, torch.bfloat16),
):
    return defect(data, f"{label} dtype", valid * 4 + invalid)


def like(data, label: str, dtype: torch.dtype) -> torch.dtype:
    """Mostly ``dtype`` (the dtype another argument must share), sometimes the other float dtype."""
    return defect(data, f"{label} dtype", (dtype,) * 9 + ({F32: F64}.get(dtype, F32),))


def cast(a: np.ndarray, dtype: torch.dtype) -> np.ndarray:
    """``a`` converted to the numpy dtype of ``dtype`` (bfloat16 has none: float32 then converted by torch)."""
    if dtype == torch.bfloat16:
        return a.astype(np.float32)
    return a.astype(torch.empty(0, dtype=dtype).numpy().dtype) if dtype != torch.bool else a != 0


def tensor_of(data, a: np.ndarray, dtype: torch.dtype, label: str, layouts=LAYOUTS) -> torch.Tensor:
    t = as_tensor(data, cast(poison(data, a, label), dtype), label, layouts)
    return t.to(torch.bfloat16) if dtype == torch.bfloat16 else t


def shape_of(data, label: str, shape: tuple[int, ...]) -> tuple[tuple[int, ...], bool]:
    """``shape``, or a broken one: a dimension added or dropped, a size changed, a huge size.

    Returns (shape, huge) where huge tells that a size no machine can hold was drawn (such a shape is
    only ever used for an expanded view).
    """
    how = defect(data, f"{label} shape", ("keep",) * 8 + ("drop", "add", "resize", "huge"))
    if how == "keep" or (how in ("drop", "resize", "huge") and not shape):
        return shape, False
    axis = data.draw(st.integers(0, max(len(shape) - 1, 0)), label=f"{label} axis")
    if how == "drop":
        return shape[:axis] + shape[axis + 1 :], False
    if how == "add":
        return shape[:axis] + (size(data, 0, 3, f"{label} new size"),) + shape[axis:], False
    if how == "resize":
        return shape[:axis] + (size(data, 0, 6, f"{label} size"),) + shape[axis + 1 :], False
    return shape[:axis] + (choose(data, f"{label} huge", HUGE_VIEW),) + shape[axis + 1 :], True


def huge_view(a: np.ndarray, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
    """A tensor of ``shape`` with one huge dimension, as an expanded view of one element (no memory)."""
    one = torch.from_numpy(cast(np.ones(1), dtype) if a.size == 0 else cast(a.ravel()[:1], dtype))
    return one.reshape((1,) * len(shape)).expand(shape)


def float_tensor(
    data, label: str, a: np.ndarray, *, dtype: torch.dtype | None = None, layouts=LAYOUTS, mutate_shape: bool = True
):
    """A float tensor from ``a`` with drawn dtype, layout, NaN/inf and (sometimes) shape; returns (t, huge)."""
    dtype = dtype or float_dtype(data, label)
    shape, huge = shape_of(data, label, a.shape) if mutate_shape else (a.shape, False)
    if huge:
        return huge_view(a, shape, dtype), True
    if shape != a.shape:
        a = np.resize(a, shape) if a.size else np.zeros(shape)
    return tensor_of(data, a, dtype, label, layouts), False


def not_a_tensor(data, label: str, t: torch.Tensor):
    """Sometimes replaces a tensor by a numpy array, a list or None (wrong types for a tensor argument)."""
    if t.numel() > 10**6:
        return t
    kind = defect(data, f"{label} type", ("tensor",) * 12 + ("numpy", "list", "none"))
    if kind == "numpy":
        return t.detach().to(F64 if t.dtype == torch.bfloat16 else t.dtype).numpy()
    if kind == "list":
        return t.tolist()
    if kind == "none":
        return None
    return t


def rotations(rng, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        axis=1,
    ).reshape(n, 3, 3)


def intrinsics(rng, n: int | None) -> np.ndarray:
    k = np.zeros((1 if n is None else n, 3, 3))
    k[:, 0, 0] = rng.uniform(50, 800, len(k))
    k[:, 1, 1] = rng.uniform(50, 800, len(k))
    k[:, 0, 2] = rng.uniform(0, 64, len(k))
    k[:, 1, 2] = rng.uniform(0, 64, len(k))
    k[:, 2, 2] = 1
    return k[0] if n is None else k


def break_intrinsics(data, k: np.ndarray) -> np.ndarray:
    how = defect(data, "K values", ("keep",) * 8 + ("singular", "last row", "zero", "huge"))
    k = k.copy()
    if how == "singular":
        k[..., 0, 0] = 0
    elif how == "last row":
        k[..., 2, 0] = 0.5
    elif how == "zero":
        k[...] = 0
    elif how == "huge":
        k[..., :2, :] *= 1e300
    return k


def allclose(a, b, tol: float, what: str) -> None:
    a = np.asarray(a.detach().to(F64) if isinstance(a, torch.Tensor) else a, np.float64)
    b = np.asarray(b.detach().to(F64) if isinstance(b, torch.Tensor) else b, np.float64)
    assert a.shape == b.shape, f"{what}: shape {a.shape} != {b.shape}"
    np.testing.assert_allclose(a, b, rtol=tol, atol=tol, equal_nan=True, err_msg=what)


def float_tol(dtype) -> float:
    return 1e-9 if dtype == F64 or dtype == np.float64 else 2e-3


MALFORMED = ("crow[0]", "crow decreasing", "crow[-1]", "crow short", "col range", "col huge", "values short")


def sparse_arg(data, how: str, a: torch.Tensor) -> tuple[torch.Tensor, bool]:
    """The CSR matrix ``a`` as a sparse argument with the defect ``how`` (``"valid"``: none); returns
    (argument, whether it is broken). Broken CSR arrays are built with ``check_invariants=False``,
    as a user can, and must never reach memory through the core's indexing."""
    crow, col, val = a.crow_indices().clone(), a.col_indices().clone(), a.values().clone()
    n, m = a.shape
    size, broken = (n, m), True
    if how == "crow[0]" and len(crow):
        crow[0] = choose(data, "crow[0] value", (1, -1, 2**62))
    elif how == "crow decreasing" and len(crow) > 2:
        crow[1] = crow[-1] + 1
    elif how == "crow[-1]" and len(crow):
        crow[-1] += choose(data, "crow[-1] delta", (1, -1, 2**40))
    elif how == "crow short" and len(crow):
        crow = crow[:-1]
    elif how == "col range" and len(col):
        col[data.draw(st.integers(0, len(col) - 1), label="col at")] = choose(data, "col value", (-1, m, m + 5))
    elif how == "col huge" and len(col):
        col[0] = choose(data, "col value", (2**62, -(2**63)))
    elif how == "values short" and len(val):
        val = val[:-1]
    elif how == "nan" and len(val):
        val[0] = float("nan")
    elif how == "non-square":
        size = (n, m + 1)
    elif how == "coo":
        return a.to_sparse_coo(), False
    elif how == "dense":
        return a.to_dense(), True
    elif how == "int values":
        val = val.to(torch.int64)
    else:
        broken = False
    return torch.sparse_csr_tensor(crow, col, val, size=size, check_invariants=False), broken


# ---------------------------------------------------------------- graph


def _faces(data, rng, label: str = "faces"):
    """Faces (F, 3) over V vertices, valid or not; returns (faces, num_vertices argument, V, huge)."""
    v = size(data, 0, 12, "V")
    f = size(data, 0, 10, "F") if v else 0
    a = rng.integers(0, max(v, 1), (f, 3))
    if f and chance(data, "degenerate face", 20):
        a[0, 1] = a[0, 0]
    if f and flaw(data, "index out of range", 15):
        a.flat[data.draw(st.integers(0, a.size - 1))] = defect(data, "bad index", (-1, v, v + 7, 2**62, -(2**63)))
    dtype = defect(
        data, f"{label} dtype", (torch.int64,) * 5 + (torch.int32, torch.int16, torch.uint8, F32, F64, torch.bool)
    )
    shape, huge = shape_of(data, label, a.shape)
    if huge:
        faces = huge_view(a, shape, dtype)
    else:
        if shape != a.shape:
            a = np.resize(a, shape) if a.size else np.zeros(shape, np.int64)
        faces = as_tensor(data, cast(a, dtype), label)
        if defect(data, f"{label} container", ("tensor",) * 4 + ("numpy", "list")) == "numpy":
            faces = as_array(data, faces.numpy(), label)
        elif flaw(data, f"{label} as list", 4):
            faces = faces.tolist()
    nv = defect(data, "num_vertices", ("V",) * 6 + ("V+3", "None", "-1", "huge", "bool", "float", "numpy int"))
    huge_nv = nv == "huge"
    nv = {
        "V": v,
        "V+3": v + 3,
        "None": None,
        "-1": -1,
        "bool": True,
        "float": float(v),
        "numpy int": np.int64(v),
        "huge": defect(data, "huge V", HUGE),
    }[nv]
    return faces, nv, v, huge or huge_nv


def _reference_edges(faces) -> np.ndarray:
    f = np.asarray(faces.numpy() if isinstance(faces, torch.Tensor) else faces, np.int64).reshape(-1, 3)
    edges = {(min(a, b), max(a, b)) for t in f for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])) if a != b}
    return np.array(sorted(edges), np.int64).reshape(-1, 2)


def _reference_adjacency(edges: np.ndarray, n: int) -> np.ndarray:
    w = np.zeros((n, n))
    w[edges[:, 0], edges[:, 1]] = w[edges[:, 1], edges[:, 0]] = 1
    return w


def _reference_laplacian(edges: np.ndarray, n: int) -> np.ndarray:
    w = _reference_adjacency(edges, n)
    deg = w.sum(1)
    dinv = np.where(deg > 0, 1 / np.sqrt(np.maximum(deg, 1)), 0)
    return np.eye(n) - dinv[:, None] * w * dinv[None, :]


def _check_csr_result(lap, n: int, dtype) -> np.ndarray:
    assert lap.layout == torch.sparse_csr and tuple(lap.shape) == (n, n) and lap.dtype == dtype
    crow, col = lap.crow_indices().numpy(), lap.col_indices().numpy()
    assert crow[0] == 0 and (np.diff(crow) >= 0).all() and crow[-1] == len(col)
    assert ((col >= 0) & (col < max(n, 1))).all()
    return lap.to_dense().to(F64).numpy()


@target("graph", "graph.mesh_edges")
def fuzz_mesh_edges(data, rec):
    faces, nv, _, huge = _faces(data, rng_of(data))
    note(rec, faces=faces, num_vertices=nv)
    out = call(rec, ("faces", "num_vertices"), graph.mesh_edges, faces, nv, huge=huge)
    if out is not REJECTED:
        assert out.dtype == torch.int64
        np.testing.assert_array_equal(out.numpy(), _reference_edges(faces))


def _graph_matrix(data, rec, build):
    """build(faces, num_vertices, dtype) on drawn, valid or not, arguments: (faces, V, dtype, the dense
    result checked as a CSR matrix, or None where it was rejected)."""
    faces, nv, _, huge = _faces(data, rng_of(data))
    dtype = defect(data, "dtype", (F32, F64, F64, torch.float16, torch.int64, np.float32, "float32"))
    note(rec, faces=faces, num_vertices=nv, dtype=dtype)
    out = call(rec, ("faces", "num_vertices", "dtype"), build, faces, nv, dtype, huge=huge)
    return faces, nv, dtype, None if out is REJECTED else _check_csr_result(out, nv, dtype)


@target("graph", "graph.adjacency")
def fuzz_adjacency(data, rec):
    faces, nv, _, dense = _graph_matrix(data, rec, graph.adjacency)
    if dense is not None:
        np.testing.assert_array_equal(dense, _reference_adjacency(_reference_edges(faces), nv))


@target("graph", "graph.laplacian")
def fuzz_laplacian(data, rec):
    faces, nv, dtype, dense = _graph_matrix(data, rec, graph.laplacian)
    if dense is not None:
        allclose(dense, _reference_laplacian(_reference_edges(faces), nv), float_tol(dtype), "laplacian")


@target("graph", "graph.largest_eigenvalue")
def fuzz_largest_eigenvalue(data, rec):
    rng = rng_of(data)
    n = size(data, 0, 10, "V")
    faces = rng.integers(0, max(n, 1), (size(data, 0, 8, "F") if n else 0, 3))
    dtype = choose(data, "values dtype", (F64, F32))
    lap = graph.laplacian(faces, n, dtype)
    how = defect(data, "lap", ("valid",) * 6 + MALFORMED + ("nan", "coo", "dense", "non-square", "int values"))
    arg, broken = sparse_arg(data, how, lap)
    tol = defect(data, "tol", (1e-8, 1e-8, 1e-3, 0.0, -1.0, float("nan"), float("inf"), 1e-300))
    max_iter = defect(data, "max_iter", (1000, 1000, 1, 3, 0, -1, 2**62, 1.5, True))
    note(rec, lap=arg, how=how, tol=tol, max_iter=max_iter)
    lam = call(rec, ("lap", "tol", "max_iter"), graph.largest_eigenvalue, arg, tol, max_iter)
    if lam is not REJECTED:
        assert not broken, f"a matrix with {how} was accepted"
        top = np.linalg.eigvalsh(_reference_laplacian(_reference_edges(faces), n)).max()
        slack = 1e-6 if dtype == F64 else 1e-4
        assert lam <= top + slack, (lam, top)
        if tol <= 1e-8 and max_iter >= n and not isinstance(max_iter, bool):
            assert abs(lam - top) <= slack, (lam, top)


@target("graph", "graph.scaled_laplacian")
def fuzz_scaled_laplacian(data, rec):
    faces, nv, _, huge = _faces(data, rng_of(data))
    lam = defect(
        data,
        "lambda_max",
        (None, None, 2.0, 1.5, 1, 0.0, -1.0, float("nan"), float("inf"), 1e-300, "2", True, np.float32(2.0)),
    )
    dtype = defect(data, "dtype", (F64, F32, torch.float16))
    note(rec, faces=faces, num_vertices=nv, lambda_max=lam, dtype=dtype)
    out = call(
        rec, ("faces", "num_vertices", "lambda_max", "dtype"), graph.scaled_laplacian, faces, nv, lam, dtype, huge=huge
    )
    if out is REJECTED:
        return
    dense = _check_csr_result(out, nv, dtype)
    lap = _reference_laplacian(_reference_edges(faces), nv)
    if lam is None:
        eig = np.linalg.eigvalsh(dense) if nv else np.zeros(0)
        assert ((eig >= -1 - 1e-4) & (eig <= 1 + 1e-4)).all(), eig
    elif lam >= 1:
        allclose(dense, 2 * lap / float(lam) - np.eye(nv), float_tol(dtype), "scaled laplacian")


# ---------------------------------------------------------------- ops


def _maybe_grad(data, label: str, t, huge: bool):
    if (
        huge
        or not isinstance(t, torch.Tensor)
        or not t.dtype.is_floating_point
        or not chance(data, f"{label} grad", 30)
    ):
        return t, False
    return t.detach().requires_grad_(), True


@target("ops", "ops.sparse_mm")
def fuzz_sparse_mm(data, rec):
    rng = rng_of(data)
    m, n, f = (size(data, 0, 5, k) for k in ("M", "N", "F"))
    b = choose(data, "B", (2, None, 1, 0))
    dtype = float_dtype(data, "x")
    a_dtype = defect(data, "a dtype", ("x",) * 6 + (F32, F64, torch.float16))
    a_dtype = dtype if a_dtype == "x" else a_dtype
    dense = rng.normal(size=(m, n)) * (rng.random((m, n)) < 0.4)
    base = torch.from_numpy(cast(dense, a_dtype)).to(a_dtype).to_sparse_csr()
    how = defect(data, "a", ("valid",) * 6 + MALFORMED + ("nan", "coo", "dense", "non-square", "int values"))
    a, broken = sparse_arg(data, how, base)
    x, huge = float_tensor(data, "x", rng.normal(size=(n, f) if b is None else (b, n, f)), dtype=dtype)
    x, grad = _maybe_grad(data, "x", x, huge)
    x = not_a_tensor(data, "x", x)
    note(rec, a=a, how=how, x=x)
    out = call(rec, ("a", "x"), ops.sparse_mm, a, x, huge=huge)
    if out is REJECTED:
        return
    assert not broken or (how == "non-square" and x.shape[-2] == n + 1), f"a with {how} accepted"
    assert out.dtype == x.dtype
    ad = (
        a.to_dense().to(F64).numpy()
        if how != "non-square"
        else np.pad(base.to_dense().to(F64).numpy(), ((0, 0), (0, 1)))
    )
    xd = x.detach().to(F64).numpy()
    if np.isfinite(xd).all():
        allclose(out, ad @ xd, float_tol(x.dtype), "sparse_mm")
    if grad:
        g = torch.from_numpy(rng.normal(size=tuple(out.shape))).to(x.dtype)
        out.backward(g)
        allclose(x.grad, ad.T @ g.to(F64).numpy(), float_tol(x.dtype), "sparse_mm grad")


def _cheb_reference(x: np.ndarray, lap: np.ndarray, w: np.ndarray, bias) -> np.ndarray:
    t = [x]
    if len(w) > 1:
        t.append(lap @ x)
    for _ in range(2, len(w)):
        t.append(2 * lap @ t[-1] - t[-2])
    y = sum(tk @ wk for tk, wk in zip(t, w))
    return y + (0 if bias is None else bias)


@target("ops", "ops.cheb_conv")
def fuzz_cheb_conv(data, rec):
    rng = rng_of(data)
    v, fin, fout = (size(data, 0, 5, k) for k in ("V", "F_in", "F_out"))
    k = defect(data, "K", (2, 1, 3, 0))
    b = choose(data, "B", (2, None, 1, 0))
    dtype = float_dtype(data, "x")
    faces = rng.integers(0, max(v, 1), (size(data, 0, 6, "faces") if v else 0, 3))
    lap_dtype = defect(data, "lap dtype", ("x",) * 6 + (F32, F64))
    lap_dtype = dtype if lap_dtype == "x" else lap_dtype
    base = graph.scaled_laplacian(faces, v, 2.0, lap_dtype if lap_dtype in (F32, F64) else F64)
    how = defect(data, "lap", ("valid",) * 6 + MALFORMED + ("nan", "coo", "dense", "non-square", "int values"))
    lap, broken = sparse_arg(data, how, base)
    x, huge = float_tensor(data, "x", rng.normal(size=(v, fin) if b is None else (b, v, fin)), dtype=dtype)
    weight, huge_w = float_tensor(data, "weight", rng.normal(size=(k, fin, fout)), dtype=dtype)
    bias = None
    if chance(data, "bias", 60):
        bias, huge_b = float_tensor(data, "bias", rng.normal(size=(fout,)), dtype=dtype)
        huge = huge or huge_b
    huge = huge or huge_w
    x, gx = _maybe_grad(data, "x", x, huge)
    weight, gw = _maybe_grad(data, "weight", weight, huge)
    x = not_a_tensor(data, "x", x)
    weight = not_a_tensor(data, "weight", weight)
    note(rec, x=x, lap=lap, how=how, weight=weight, bias=bias)
    y = call(rec, ("x", "lap", "weight", "bias"), ops.cheb_conv, x, lap, weight, bias, huge=huge)
    if y is REJECTED:
        return
    assert not broken, f"lap with {how} accepted"
    ld = lap.to_dense().to(F64).numpy()
    xd, wd = x.detach().to(F64).numpy(), weight.detach().to(F64).numpy()
    bd = None if bias is None else bias.to(F64).numpy()
    if np.isfinite(xd).all():
        allclose(y, _cheb_reference(xd, ld, wd, bd), float_tol(dtype) * 10, "cheb_conv")
    if (gx or gw) and y.numel() and np.isfinite(xd).all():
        g = torch.from_numpy(rng.normal(size=tuple(y.shape))).to(dtype)
        y.backward(g)
        x2 = torch.from_numpy(xd).requires_grad_()
        w2 = torch.from_numpy(wd).requires_grad_()
        lap64 = (
            base.to(F64)
            if how == "coo"
            else torch.sparse_csr_tensor(lap.crow_indices(), lap.col_indices(), lap.values().to(F64), size=lap.shape)
        )
        y2 = _chebconv._cheb_conv_torch(
            x2 if x2.dim() == 3 else x2[None], lap64, w2, None if bd is None else torch.from_numpy(bd)
        )
        y2.reshape(y.shape).backward(g.to(F64))
        if gx:
            allclose(x.grad, x2.grad, float_tol(dtype) * 10, "cheb_conv grad x")
        if gw:
            allclose(weight.grad, w2.grad, float_tol(dtype) * 10, "cheb_conv grad weight")


@target("ops", "ops.procrustes")
def fuzz_procrustes(data, rec):
    rng = rng_of(data)
    b = choose(data, "B", (2, None, 1, 0))
    n = size(data, 0, 8, "N")
    shape = (n, 3) if b is None else (b, n, 3)
    config = choose(data, "points", ("random",) * 4 + ("coincident", "collinear", "planar", "far"))
    src = rng.normal(size=shape) * 50
    if config == "coincident":
        src[...] = src[..., :1, :]
    elif config == "collinear":
        src = rng.normal(size=shape[:-1] + (1,)) * np.array([1.0, 2.0, 3.0])
    elif config == "planar":
        src[..., 2] = 0
    elif config == "far":
        src += 1e6
    rot = rotations(rng, 1)[0]
    dst = src @ rot.T + rng.normal(size=3) * 100
    dtype = float_dtype(data, "src")
    s, huge_s = float_tensor(data, "src", src, dtype=dtype)
    d, huge_d = float_tensor(data, "dst", dst, dtype=like(data, "dst", dtype))
    w, huge_w = None, False
    wk = defect(data, "weights", ("none", "none", "shared", "batched", "negative", "zero"))
    if wk != "none":
        wshape = (n,) if wk == "shared" or b is None else (b, n)
        wa = rng.uniform(0, 2, wshape) * (-1 if wk == "negative" else 0 if wk == "zero" else 1)
        w, huge_w = float_tensor(data, "weights", wa, dtype=dtype)
    huge = huge_s or huge_d or huge_w
    s, grad = _maybe_grad(data, "src", s, huge)
    s = not_a_tensor(data, "src", s)
    note(rec, src=s, dst=d, weights=w, config=config)
    R = call(rec, ("src", "dst", "weights"), ops.procrustes, s, d, w, huge=huge)
    if R is REJECTED:
        return
    assert R.dtype == s.dtype and R.shape == s.shape[:-2] + (3, 3)
    Rd = R.detach().to(F64).reshape(-1, 3, 3).numpy()
    tol = 1e-6 if s.dtype == F64 else 1e-4
    allclose(Rd @ np.swapaxes(Rd, 1, 2), np.broadcast_to(np.eye(3), Rd.shape), tol, "R R^T = I")
    allclose(np.linalg.det(Rd), np.ones(len(Rd)), tol, "det R = 1")
    if config in ("random", "far") and wk in ("none", "shared", "batched"):
        ref = _procrustes._procrustes_torch(s.detach(), d, w)
        allclose(R, ref, 1e-6 if s.dtype == F64 else 2e-3, "procrustes C++ vs torch")
    if grad and R.numel():
        R.sum().backward()
        assert torch.isfinite(s.grad).all(), "procrustes grad not finite"


# ---------------------------------------------------------------- geometry


def _pixels_and_K(data, rng):
    b = choose(data, "B", (2, None, 1, 0))
    kb = choose(data, "K batched", (False, True))
    dtype = float_dtype(data, "uv")
    uv, huge_uv = float_tensor(data, "uv", rng.uniform(-20, 84, (2,) if b is None else (b, 2)), dtype=dtype)
    k = break_intrinsics(data, intrinsics(rng, (b or 1) if kb else None))
    K, huge_k = float_tensor(data, "K", k, dtype=like(data, "K", uv.dtype))
    return uv, K, huge_uv or huge_k


@target("geometry", "geometry.ray_rotation")
def fuzz_ray_rotation(data, rec):
    rng = rng_of(data)
    uv, K, huge = _pixels_and_K(data, rng)
    uv, grad_uv = _maybe_grad(data, "uv", uv, huge)
    K, grad_k = _maybe_grad(data, "K", K, huge)
    uv = not_a_tensor(data, "uv", uv)
    note(rec, uv=uv, K=K)
    R = call(rec, ("uv", "K"), geometry.ray_rotation, uv, K, huge=huge)
    if R is REJECTED:
        return
    ref = _camera._ray_rotation_torch(uv.detach(), K.detach())
    tol = 1e-9 if uv.dtype == F64 else 1e-4
    allclose(R, ref, tol, "ray_rotation C++ vs torch")
    Rd = R.detach().to(F64).reshape(-1, 3, 3).numpy()
    allclose(Rd @ np.swapaxes(Rd, 1, 2), np.broadcast_to(np.eye(3), Rd.shape), tol * 10, "R R^T = I")
    if (grad_uv or grad_k) and R.numel():
        g = torch.from_numpy(rng.normal(size=tuple(R.shape))).to(R.dtype)
        R.backward(g)
        uv2, K2 = uv.detach().clone().requires_grad_(), K.detach().clone().requires_grad_()
        _camera._ray_rotation_torch(uv2, K2).backward(g)
        gtol = 1e-7 if uv.dtype == F64 else 1e-2
        if grad_uv:
            allclose(uv.grad, uv2.grad, gtol, "ray_rotation grad uv")
        if grad_k:
            allclose(K.grad, K2.grad, gtol, "ray_rotation grad K")


@target("geometry", "geometry.project")
def fuzz_project(data, rec):
    rng = rng_of(data)
    b = choose(data, "B", (None, 2, 1, 0))
    n = size(data, 0, 6, "N")
    dtype = float_dtype(data, "points")
    pts = rng.normal(size=(n, 3) if b is None else (b, n, 3)) * 50
    pts[..., 2] += choose(data, "depth", (500.0, 0.0, -500.0))
    points, huge = float_tensor(data, "points", pts, dtype=dtype)
    args = {"K": break_intrinsics(data, intrinsics(rng, choose(data, "K batched", (None, b or 1))))}
    if chance(data, "pose", 60):
        pose_b = choose(data, "pose batched", (None, b or 1))
        args["R"] = rotations(rng, pose_b or 1)[0 if pose_b is None else slice(None)]
        args["t"] = rng.normal(size=(3,) if pose_b is None else (pose_b, 3)) * 10
    tensors = {}
    for name, a in args.items():
        tensors[name], h = float_tensor(data, name, a, dtype=like(data, name, dtype))
        huge = huge or h
    note(rec, points=points, **tensors)
    uv = call(rec, ("points", "K", "R", "t"), geometry.project, points, huge=huge, **tensors)
    if uv is REJECTED:
        return
    ref = _camera._project_torch(points, **tensors)
    if max(float(t.abs().max()) if t.numel() else 0.0 for t in (points, *tensors.values())) < 1e100:
        # (near float max, the C++ pass's folded K (R x + t) and torch's K (x / z) overflow differently)
        allclose(uv, ref, 1e-7 if dtype == F64 else 1e-2, "project C++ vs torch")


@target("geometry", "geometry.lift_pose")
def fuzz_lift_pose(data, rec):
    rng = rng_of(data)
    uv, K, huge = _pixels_and_K(data, rng)
    b = uv.shape[0] if uv.dim() == 2 and uv.shape[0] <= 64 else None
    R_allo, h1 = float_tensor(
        data, "R_allo", rotations(rng, b or 1) if b is not None else rotations(rng, 1)[0], dtype=uv.dtype
    )
    dist, h2 = float_tensor(data, "distance", rng.uniform(-10, 1000, () if b is None else (b,)), dtype=uv.dtype)
    huge = huge or h1 or h2
    note(rec, R_allo=R_allo, uv=uv, distance=dist, K=K)
    out = call(rec, ("R_allo", "uv", "distance", "K"), geometry.lift_pose, R_allo, uv, dist, K, huge=huge)
    if out is REJECTED:
        return
    R, t = out
    Rc = _camera._ray_rotation_torch(uv, K)
    tol = 1e-9 if uv.dtype == F64 else 1e-4
    # a batch of one in any argument makes the result batched: compare broadcast
    allclose(R, torch.broadcast_to(Rc @ R_allo, R.shape), tol, "lift_pose R = R_c R_a")
    t_ref = (Rc @ torch.tensor([0.0, 0.0, 1.0], dtype=uv.dtype)) * dist[..., None]
    allclose(t, torch.broadcast_to(t_ref, t.shape), tol * 1e3, "lift_pose t")


@target("geometry", "geometry.orthonormalize")
def fuzz_orthonormalize(data, rec):
    rng = rng_of(data)
    lead = choose(data, "batch shape", ((), (4,), (2, 3), (0,)))
    kind = choose(data, "matrices", ("noisy rotations", "random", "zero", "rank 1", "reflections"))  # all valid
    m = rotations(rng, int(np.prod(lead, dtype=np.int64)) or 1)[: int(np.prod(lead, dtype=np.int64))].reshape(
        lead + (3, 3)
    )
    if kind == "noisy rotations":
        m = m + rng.normal(size=m.shape) * 0.05
    elif kind == "random":
        m = rng.normal(size=m.shape) * 10
    elif kind == "zero":
        m = np.zeros_like(m)
    elif kind == "rank 1":
        m = rng.normal(size=lead + (3, 1)) * rng.normal(size=lead + (1, 3))
    else:
        m = -m
    R, huge = float_tensor(data, "R", m)
    R = not_a_tensor(data, "R", R)
    note(rec, R=R, matrices=kind)
    out = call(rec, ("R",), geometry.orthonormalize, R, huge=huge)
    if out is REJECTED:
        return
    assert out.shape == R.shape and out.dtype == R.dtype
    o = out.to(F64).reshape(-1, 3, 3).numpy()
    tol = 1e-9 if R.dtype == F64 else 1e-5
    allclose(o @ np.swapaxes(o, 1, 2), np.broadcast_to(np.eye(3), o.shape), tol, "R R^T = I")
    allclose(np.linalg.det(o), np.ones(len(o)), tol, "det R = 1")
    m64 = R.to(F64).reshape(-1, 3, 3).numpy()
    sv = np.linalg.svd(m64, compute_uv=False) if R.numel() else np.ones((0, 3))
    if (
        R.numel()
        and (sv[:, 1] + np.sign(np.linalg.det(m64)) * sv[:, 2] > 1e-6 * sv[:, 0]).all()
        and R.abs().max() < 1e100
    ):
        # the special polar factor is unique iff s_2 + det(M) s_3 > 0 (not for an expanded view's rank-1
        # matrix, nor for a reflected rotation): there the torch path must agree
        ref = _rotations._special_polar(R.reshape(-1, 3, 3)).reshape(R.shape)
        allclose(out, ref, 1e-7 if R.dtype == F64 else 1e-3, "orthonormalize C++ vs torch")


@target("geometry", "geometry.lifting.mask_box_diagonal")
def fuzz_mask_box_diagonal(data, rec):
    rng = rng_of(data)
    shape = (
        (size(data, 0, 3, "B"),) + choose(data, "channel", ((), (1,))) + (size(data, 0, 9, "H"), size(data, 0, 9, "W"))
    )
    m = rng.random(shape) * (rng.random(shape) < choose(data, "density", (0.3, 0.0, 1.0)))
    mask, huge = float_tensor(data, "mask", m)
    threshold = defect(data, "threshold", (0.5, 0.0, -1.0, float("nan"), float("inf")))
    min_fraction = choose(data, "min_fraction", (0.0, 0.2, 1.0))
    if flaw(data, "min_fraction out of range", 20):
        min_fraction = choose(data, "min_fraction defect", (-0.5, float("nan"), 2.0))
    mask = not_a_tensor(data, "mask", mask)
    note(rec, mask=mask, threshold=threshold, min_fraction=min_fraction)
    out = call(rec, ("mask", "min_fraction"), _lifting.mask_box_diagonal, mask, threshold, min_fraction, huge=huge)
    if out is REJECTED:
        return
    flat = mask[:, 0] if mask.dim() == 4 else mask
    if min_fraction > 0 and flat.numel():  # the reference of the speckle removal: OpenCV's components
        flat = torch.from_numpy(_lifting.drop_speckle(flat.detach().cpu().numpy(), threshold, min_fraction))
    allclose(out, _lifting._mask_box_diagonal_torch(flat, threshold), 1e-6, "mask_box_diagonal C++ vs torch")


@target("geometry", "geometry.lifting.lift_network_outputs")
def fuzz_lift_network_outputs(data, rec):
    rng = rng_of(data)
    uv, K, huge = _pixels_and_K(data, rng)
    b = uv.shape[0] if uv.dim() == 2 and uv.shape[0] <= 64 else 1
    raw = rotations(rng, b) + rng.normal(size=(b, 3, 3)) * choose(data, "R_allo noise", (1e-4, 0.3))
    R_allo, h1 = float_tensor(data, "R_allo", raw, dtype=like(data, "R_allo", uv.dtype))
    shape = (b,) + choose(data, "channel", ((), (1,))) + (size(data, 0, 9, "H"), size(data, 0, 9, "W"))
    m = rng.random(shape) * (rng.random(shape) < choose(data, "density", (0.3, 0.0, 1.0)))
    mask, h2 = float_tensor(data, "mask", m, dtype=like(data, "mask", uv.dtype))
    pts = rng.normal(size=(size(data, 0, 12, "N points"), 3)) * 20
    points, h3 = float_tensor(data, "points", pts, dtype=like(data, "points", F64))
    if isinstance(K, torch.Tensor) and not huge and not flaw(data, "K of uv's dtype", 10):
        K = K.to(F64)  # the kernel's K is float64 whatever the network's dtype (a huge view stays one)
    threshold = defect(data, "threshold", (0.5, 0.0, -1.0, float("nan")))
    min_fraction = choose(data, "min_fraction", (0.0, 0.2, 1.0))
    if flaw(data, "min_fraction out of range", 20):
        min_fraction = choose(data, "min_fraction defect", (-0.5, float("nan"), 2.0))
    distance = defect(data, "reference_distance", (1000.0, 0.0, -5.0, float("nan"), float("inf")))
    iterations = defect(data, "iterations", (3, 1, 0, -1, 1.5, True))
    mask = not_a_tensor(data, "mask", mask)
    huge = huge or h1 or h2 or h3
    note(
        rec,
        R_allo=R_allo,
        uv=uv,
        mask=mask,
        K=K,
        points=points,
        threshold=threshold,
        min_fraction=min_fraction,
        reference_distance=distance,
        iterations=iterations,
    )
    names = (
        "R_allo",
        "R",
        "uv",
        "mask",
        "K",
        "points",
        "threshold",
        "reference_distance",
        "iterations",
        "min_fraction",
        "box_diagonal",
        "t",
    )
    with torch.no_grad():
        out = call(
            rec,
            names,
            _lifting.lift_network_outputs,
            R_allo,
            uv,
            mask,
            K,
            points,
            threshold,
            distance,
            iterations,
            min_fraction,
            huge=huge,
        )
        if out is REJECTED:
            return
        # the reference: the three public functions on float64 copies
        R_a = _rotations.orthonormalize(R_allo.to(F64))
        box = _lifting.mask_box_diagonal(mask.to(F64), threshold, min_fraction)
        ref = _lifting.lift_from_mask_box(R_a, uv.to(F64), box, K, points, distance, iterations)
    allclose(out[0], R_a, 1e-12, "lift_network_outputs R_a vs orthonormalize")
    allclose(out[1], ref[0], 1e-9, "lift_network_outputs R vs the three steps")
    allclose(out[2], ref[1], 1e-9, "lift_network_outputs t vs the three steps")


@target("geometry", "geometry.lifting.lift_from_mask_box")
def fuzz_lift_from_mask_box(data, rec):
    rng = rng_of(data)
    uv, K, huge = _pixels_and_K(data, rng)
    b = uv.shape[0] if uv.dim() == 2 and uv.shape[0] <= 64 else 1
    R_allo, h1 = float_tensor(data, "R_allo", rotations(rng, b), dtype=like(data, "R_allo", uv.dtype))
    box, h2 = float_tensor(data, "box_diagonal", rng.uniform(-5, 80, (b,)), dtype=like(data, "box", uv.dtype))
    pts = rng.normal(size=(size(data, 0, 12, "N points"), 3)) * 20
    points, h3 = float_tensor(data, "points", pts, dtype=like(data, "points", uv.dtype))
    distance = defect(data, "reference_distance", (1000.0, 0.0, -5.0, float("nan"), float("inf")))
    # iterations are a loop count, not a size: no huge values (the loop would take that long)
    iterations = defect(data, "iterations", (3, 1, 0, -1, 1.5, True))
    huge = huge or h1 or h2 or h3
    note(
        rec,
        R_allo=R_allo,
        uv=uv,
        box_diagonal=box,
        K=K,
        points=points,
        reference_distance=distance,
        iterations=iterations,
    )
    names = ("R_allo", "uv", "box_diagonal", "K", "points", "reference_distance", "iterations", "t")
    out = call(rec, names, _lifting.lift_from_mask_box, R_allo, uv, box, K, points, distance, iterations, huge=huge)
    if out is REJECTED:
        return
    ref = _lifting._lift_from_mask_box_torch(R_allo, uv, box, K, points, distance, iterations)
    tol = 1e-6 if uv.dtype == F64 else 1e-2
    allclose(out[0], ref[0], tol, "lift R C++ vs torch")
    allclose(out[1], ref[1], tol, "lift t C++ vs torch")


# ---------------------------------------------------------------- metrics


def np_float(data, label: str, a: np.ndarray, dtype=None):
    """A float numpy array or CPU tensor argument with drawn dtype, layout, NaN/inf and shape."""
    dtype = dtype or defect(
        data, f"{label} dtype", (np.float64,) * 4 + (np.float32,) * 3 + (np.float16, np.int64, ">f8")
    )
    shape, huge = shape_of(data, label, a.shape)
    if huge:
        return np.broadcast_to(np.ones(1, dtype), shape), True
    if shape != a.shape:
        a = np.resize(a, shape) if a.size else np.zeros(shape)
    a = as_array(data, poison(data, a, label).astype(dtype), label)
    if defect(data, f"{label} type", ("numpy",) * 4 + ("tensor", "list")) == "tensor" and a.dtype.isnative:
        return torch.from_numpy(np.array(a)), False
    if flaw(data, f"{label} as list", 3):
        return a.tolist(), False
    return a, False


def _to64(x) -> np.ndarray:
    return np.asarray(x.points if isinstance(x, metrics.ModelIndex) else x, np.float64)


def _poses(data, rng, dtype):
    p = choose(data, "P", (None, 3, 1, 0))
    single = p is None
    n = 1 if single else p
    R_gt, R_est = rotations(rng, n), rotations(rng, n)
    if flaw(data, "R_est not a rotation", 10):
        R_est = R_est * 1.5
    t_gt = rng.normal(size=(n, 3)) * 20 + np.array([0, 0, 600])
    t_est = t_gt + rng.normal(size=(n, 3)) * 20
    if chance(data, "behind the camera", 10):
        t_est[:, 2] = -600
    shapes = {
        "R": (3, 3) if single else (n, 3, 3),
        "t": choose(data, "t form", ((3,), (3, 1))) if single else choose(data, "t form", ((n, 3), (n, 3, 1))),
    }
    out, huge = {}, False
    for name, a in (("R_gt", R_gt), ("t_gt", t_gt), ("R_est", R_est), ("t_est", t_est)):
        a = a.reshape(shapes[name[0]])
        if not single and n and chance(data, f"{name} single", 10):
            a = a[0]
        out[name], h = np_float(data, name, a, like_np(data, name, dtype))
        huge = huge or h
    return out, huge


def like_np(data, label: str, dtype):
    return defect(data, f"{label} dtype", (dtype,) * 9 + ({np.float32: np.float64}.get(dtype, np.float32),))


def _transform(R: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """R x + t for poses R (3, 3)/(P, 3, 3), t (3,)/(3, 1)/(P, 3)/(P, 3, 1), broadcast: (P, N, 3) or (N, 3)."""
    if t.ndim >= 2 and t.shape[-1] == 1:
        t = t[..., 0]
    return x @ np.swapaxes(R, -1, -2) + t[..., None, :]


def _pose_arrays(poses):
    return [
        np.asarray(poses[k].numpy() if isinstance(poses[k], torch.Tensor) else poses[k], np.float64)
        for k in ("R_gt", "t_gt", "R_est", "t_est")
    ]


def _model_points(data, rng):
    n = defect(data, "N points", (20, 1, 7, 0))
    pts = rng.normal(size=(n, 3)) * 30
    if n and chance(data, "duplicate points", 15):
        pts[n // 2 :] = pts[0]
    dtype = choose(data, "points dtype", (np.float64, np.float32))
    points, huge = np_float(data, "points", pts, dtype)
    return points, huge, dtype


@target("metrics", "metrics.ModelIndex.query")
def fuzz_model_index(data, rec):
    rng = rng_of(data)
    points, huge, dtype = _model_points(data, rng)
    note(rec, points=points)
    index = call(rec, ("points",), metrics.ModelIndex, points, huge=huge)
    if index is REJECTED:
        return
    q, huge_q = np_float(
        data, "queries", rng.normal(size=(size(data, 0, 12, "size"), 3)) * 40, like_np(data, "queries", dtype)
    )
    note(rec, queries=q)
    out = call(rec, ("queries",), index.query, q, huge=huge_q)
    if out is REJECTED:
        return
    dist, idx = out
    qd, pd = np.asarray(q, np.float64), _to64(index)
    brute = np.linalg.norm(qd[:, None] - pd[None], axis=-1).min(1) if len(qd) else np.zeros(0)
    allclose(dist, brute, 1e-9 if dtype == np.float64 else 1e-3, "nearest distance")
    allclose(
        np.linalg.norm(qd - pd[idx], axis=-1) if len(qd) else np.zeros(0),
        brute,
        1e-9 if dtype == np.float64 else 1e-3,
        "nearest index",
    )


def _metric_case(data, rec, which: str):
    rng = rng_of(data)
    points, huge, dtype = _model_points(data, rng)
    if which == "adi" and not huge and chance(data, "as ModelIndex", 40):
        try:
            points = metrics.ModelIndex(points)
        except (TypeError, ValueError):
            pass
    poses, huge_p = _poses(data, rng, dtype)
    args = dict(poses)
    names = ("points", "R_gt", "t_gt", "R_est", "t_est")
    if which == "proj2d":
        k = break_intrinsics(data, intrinsics(rng, None))
        args = {"K": np_float(data, "K", k, like_np(data, "K", dtype))[0], **poses}
        names += ("K",)
    note(rec, points=points, **args)
    fn = {"add": metrics.add, "adi": metrics.adi, "proj2d": metrics.proj2d}[which]
    out = call(rec, names, fn, points, *args.values(), huge=huge or huge_p)
    if out is REJECTED:
        return
    x = _to64(points)
    Rg, tg, Re, te = _pose_arrays(poses)
    yg, ye = _transform(Rg, tg, x), _transform(Re, te, x)
    if which == "add":
        ref = np.linalg.norm(ye - yg, axis=-1).mean(-1)
    elif which == "adi":
        ref = np.linalg.norm(yg[..., :, None, :] - ye[..., None, :, :], axis=-1).min(-1).mean(-1)
    else:
        K = np.asarray(args["K"], np.float64)

        def pix(y):
            p = y @ K.T
            return p[..., :2] / p[..., 2:]

        # points behind the camera are projected as the BOP toolkit does; the camera plane has no image
        on_plane = (yg[..., 2] == 0).any(-1) | (ye[..., 2] == 0).any(-1)
        with np.errstate(all="ignore"):
            ref = np.where(on_plane, np.inf, np.linalg.norm(pix(ye) - pix(yg), axis=-1).mean(-1))
    ref = np.broadcast_to(ref, np.shape(out)) if np.ndim(out) else float(np.ravel(ref)[0])
    tol = 1e-7 if dtype == np.float64 else 1e-2
    np.testing.assert_allclose(out, ref, rtol=tol, atol=tol * np.abs(ref).max(initial=1), err_msg=which)


@target("metrics", "metrics.add")
def fuzz_add(data, rec):
    _metric_case(data, rec, "add")


@target("metrics", "metrics.adi")
def fuzz_adi(data, rec):
    _metric_case(data, rec, "adi")


@target("metrics", "metrics.proj2d")
def fuzz_proj2d(data, rec):
    _metric_case(data, rec, "proj2d")


# ---------------------------------------------------------------- render


def _mesh(data, rng, k: int, dtype):
    v = size(data, 0, 8, f"objects[{k}] V")
    f = size(data, 0, 8, f"objects[{k}] F") if v else 0
    vertices = rng.normal(size=(v, 3)) * 30
    faces = rng.integers(0, max(v, 1), (f, 3))
    if f and flaw(data, "bad face index", 10):
        faces[0, 0] = defect(data, "face index", (-1, v, 2**62))
    if f and chance(data, "degenerate face", 20):
        faces[0, 1] = faces[0, 0]
    vert, huge = np_float(data, f"objects[{k}].vertices", vertices, dtype)
    fdt = defect(data, f"objects[{k}].faces dtype", (np.int64,) * 8 + (np.int32, np.float64))
    fa = as_array(data, faces.astype(fdt), f"objects[{k}].faces")
    R = rotations(rng, 1)[0]
    t = np.array([0.0, 0.0, choose(data, "distance", (300.0, 50.0, 5.0, -300.0))]) + rng.normal(size=3) * 5
    colors = normals = None
    if chance(data, "colors", 40):
        colors = rng.random((v, choose(data, "color channels", (3, 4)))) * defect(data, "color range", (1.0, 1.0, 2.0))
        if chance(data, "uint8 colors", 50):
            colors = (colors * 255).clip(0, 255).astype(np.uint8)
        colors = poison(data, colors, "colors") if colors.dtype != np.uint8 else colors
    if chance(data, "normals", 30):
        normals = poison(data, rng.normal(size=(v, 3)), "normals")
    return rendering.RenderObject(vert, fa, poison(data, R, "R"), poison(data, t, "t"), colors, normals), huge


def _scene(data, rng):
    n = choose(data, "objects", (1, 2, 0, 3))
    dtype = choose(data, "vertices dtype", (np.float64, np.float32))
    objects, huge = [], False
    for k in range(n):
        o, h = _mesh(data, rng, k, dtype)
        objects.append(o)
        huge = huge or h
    kind = defect(data, "size", ("small",) * 8 + ("zero", "negative", "huge", "max side + 1", "float", "bool"))
    h = size(data, 1, 24, "height")
    w = size(data, 1, 24, "width")
    if kind != "small":
        h = {
            "zero": 0,
            "negative": -4,
            "huge": defect(data, "huge side", HUGE),
            "max side + 1": rendering.MAX_SIDE + 1,
            "float": float(h),
            "bool": True,
        }[kind]
    K = np.array([[40.0, 0, w / 2 if isinstance(w, int) else 8], [0, 40.0, 8], [0, 0, 1]])
    K = break_intrinsics(data, K)
    return objects, K, h, w, huge


@target("render", "render.render")
def fuzz_render(data, rec):
    rng = rng_of(data)
    objects, K, h, w, huge = _scene(data, rng)
    kwargs = {}
    if chance(data, "outputs", 30):
        kwargs["outputs"] = defect(data, "outputs value", (("rgb",), ("depth",), ("ids",), (), "rgb", ("normals",), 3))
    if chance(data, "near", 20):
        kwargs["near"] = defect(data, "near value", (10.0, 0.0, -1.0, float("nan"), 1e308))
    if chance(data, "light", 15):
        kwargs["light"] = defect(data, "light value", ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (float("inf"), 0, 0), (1, 2)))
    if chance(data, "shading", 15):
        kwargs["ambient"] = defect(data, "ambient value", (0.5, -1.0, float("nan")))
    if chance(data, "background", 15):
        kwargs["background"] = defect(data, "background value", ((9, 9, 9), (256, 0, 0), (-1, 0, 0), (1.5, 0, 0), (1,)))
    if chance(data, "origin", 20):
        kwargs["origin"] = defect(data, "origin value", ((-5, 3), (2**30, 0), (0.5, 0), (1,)))
    note(
        rec,
        objects=[(describe(o.vertices), describe(o.faces)) for o in objects],
        K=K.tolist(),
        height=h,
        width=w,
        **kwargs,
    )
    names = ("objects", "K", "height", "width", "outputs", "near", "light", "ambient", "background", "origin")
    out = call(rec, names, rendering.render, objects, K, h, w, huge=huge, **kwargs)
    if out is REJECTED:
        return
    wanted = set(
        (kwargs.get("outputs", ("rgb", "depth", "ids")),)
        if isinstance(kwargs.get("outputs"), str)
        else kwargs.get("outputs", ("rgb", "depth", "ids"))
    )
    for name, dtype, shape in (("rgb", np.uint8, (h, w, 3)), ("depth", np.float32, (h, w)), ("ids", np.int32, (h, w))):
        img = getattr(out, name)
        assert (img is None) == (name not in wanted), name
        if img is not None:
            assert img.dtype == dtype and img.shape == shape, (name, img.dtype, img.shape)
    if out.ids is not None:
        assert ((out.ids >= -1) & (out.ids < len(objects))).all()
    if out.depth is not None:
        near = kwargs.get("near", 1.0)
        drawn = out.depth > 0
        assert np.isfinite(out.depth).all() and (out.depth[drawn] >= near * (1 - 1e-6)).all()
        if out.ids is not None:
            np.testing.assert_array_equal(drawn, out.ids >= 0)
    if out.rgb is not None and out.ids is not None:
        bg = np.asarray(kwargs.get("background", (0, 0, 0)), np.uint8)
        assert (out.rgb[out.ids < 0] == bg).all()


@target("render", "render.render_masks")
def fuzz_render_masks(data, rec):
    rng = rng_of(data)
    objects, K, h, w, huge = _scene(data, rng)
    note(rec, objects=[(describe(o.vertices), describe(o.faces)) for o in objects], K=K.tolist(), height=h, width=w)
    m = call(rec, ("objects", "K", "height", "width", "near"), rendering.render_masks, objects, K, h, w, huge=huge)
    if m is REJECTED:
        return
    n = len(objects)
    assert m.full.shape == m.visible.shape == (n, h, w)
    assert not (m.visible & ~m.full).any(), "a visible pixel outside the object's full mask"
    np.testing.assert_array_equal(m.px_count_visib, m.visible.sum(axis=(1, 2)))
    assert (m.px_count_all >= m.full.sum(axis=(1, 2))).all()
    assert ((m.visib_fract >= 0) & (m.visib_fract <= 1)).all()
    assert not m.visible.sum(0).max(initial=0) > 1, "a pixel visible for two objects"


# ---------------------------------------------------------------- raw _core entry points


def _csr(rng, rows: int, cols: int, dtype) -> list[np.ndarray]:
    dense = rng.normal(size=(rows, cols)) * (rng.random((rows, cols)) < 0.5)
    r, c = np.nonzero(dense)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=rows))]).astype(np.int64)
    return [indptr, c.astype(np.int64), dense[r, c].astype(dtype)]


def _core_calls(rng, dt) -> dict[str, tuple]:
    """A valid call of every raw entry point on small random buffers: name -> (function, args)."""
    B, N, V, F, K, FIN, FOUT, P = 2, 5, 4, 3, 3, 2, 3, 2

    def f(*shape):
        return rng.normal(size=shape).astype(dt)

    def e(*shape, dtype=None):
        return np.empty(shape, dtype or dt)

    faces = rng.integers(0, V, (F, 3)).astype(np.int64)
    edges = graph.mesh_edges(faces, V).numpy()
    nnz = 2 * len(edges) + V
    lap = _csr(rng, V, V, dt)
    src, dst, w = f(B, N, 3), f(B, N, 3), np.abs(f(B, N))
    aux = e(B, 28, dtype=np.float64)
    _core.procrustes_forward(src, dst, w, e(B, 3, 3), aux)
    Kb = intrinsics(rng, 1).astype(dt)
    pts = f(N, 3)
    tree = (_core.KDTree64 if dt == np.float64 else _core.KDTree32)(pts)
    cells = (_core.CellLists64 if dt == np.float64 else _core.CellLists32)(tree)
    Rs, ts = rotations(rng, P).astype(dt), (f(P, 3) + np.array([0, 0, 500])).astype(dt)
    nv_r, nf_r = 4, 2
    return {
        "mesh_edges": (_core.mesh_edges, [faces, V, e(3 * F, 2, dtype=np.int64)]),
        "laplacian_csr": (
            _core.laplacian_csr,
            [edges, V, 1.0, 0.0, e(V + 1, dtype=np.int64), e(nnz, dtype=np.int64), e(nnz)],
        ),
        "csr_largest_eigenvalue": (_core.csr_largest_eigenvalue, lap + [1e-8, 100]),
        "sparse_mm_forward": (_core.sparse_mm_forward, lap + [f(B, V, FIN), e(B, V, FIN)]),
        "sparse_mm_backward": (_core.sparse_mm_backward, lap + [f(B, V, FIN), e(B, V, FIN)]),
        "cheb_conv_forward": (
            _core.cheb_conv_forward,
            lap + [f(B, V, FIN), f(K, FIN, FOUT), f(FOUT), e(B, V, K - 1, FIN), e(B, V, FOUT)],
        ),
        "cheb_conv_backward": (
            _core.cheb_conv_backward,
            lap
            + [
                f(B, V, FIN),
                f(B, V, K - 1, FIN),
                f(K, FIN, FOUT),
                f(B, V, FOUT),
                e(B, V, FIN),
                e(K, FIN, FOUT),
                e(FOUT),
            ],
        ),
        # F_out < F_in: the output-space form, which takes a (0,) z
        "cheb_conv_forward_output_space": (
            _core.cheb_conv_forward,
            lap + [f(B, V, FOUT), f(K, FOUT, FIN), f(FIN), e(0), e(B, V, FIN)],
        ),
        "cheb_conv_backward_output_space": (
            _core.cheb_conv_backward,
            lap + [f(B, V, FOUT), e(0), f(K, FOUT, FIN), f(B, V, FIN), e(B, V, FOUT), e(K, FOUT, FIN), e(FIN)],
        ),
        "procrustes_forward": (_core.procrustes_forward, [src, dst, w, e(B, 3, 3), e(B, 28, dtype=np.float64)]),
        "procrustes_backward": (
            _core.procrustes_backward,
            [src, dst, w, aux, f(B, 3, 3), e(B, N, 3), e(B, N, 3), e(B, N)],
        ),
        "ray_rotation_forward": (_core.ray_rotation_forward, [f(B, 2), Kb, e(B, 3), e(B, 3, 3)]),
        "ray_rotation_backward": (_core.ray_rotation_backward, [f(B, 2), Kb, f(B, 3), f(B, 3, 3), e(B, 2), e(1, 3, 3)]),
        "project_points": (_core.project_points, [f(B, N, 3) + np.array([0, 0, 9], dt), Kb, Rs, ts, e(B, N, 2)]),
        "KDTree": (_core.KDTree64 if dt == np.float64 else _core.KDTree32, [pts]),
        "CellLists": (_core.CellLists64 if dt == np.float64 else _core.CellLists32, [tree]),
        "kdtree_nearest": (_core.kdtree_nearest, [tree, f(6, 3), e(6), e(6, dtype=np.int64)]),
        "pose_error_add": (
            _core.pose_error_add,
            [pts, Rs, ts, Rs[::-1].copy(), ts[::-1].copy(), e(P, dtype=np.float64)],
        ),
        "pose_error_adi": (
            _core.pose_error_adi,
            [cells, Rs, ts, Rs[::-1].copy(), ts[::-1].copy(), e(P, dtype=np.float64)],
        ),
        "pose_error_proj": (
            _core.pose_error_proj,
            [pts, np.repeat(Kb, P, 0), Rs, ts, Rs[::-1].copy(), ts[::-1].copy(), e(P, dtype=np.float64)],
        ),
        "pose_error_mssd": (
            _core.pose_error_mssd,
            [
                pts,
                rotations(rng, 2).astype(dt),
                f(2, 3),
                Rs,
                ts,
                Rs[::-1].copy(),
                ts[::-1].copy(),
                e(P, dtype=np.float64),
            ],
        ),
        "pose_error_mspd": (
            _core.pose_error_mspd,
            [
                pts,
                np.repeat(Kb, P, 0),
                rotations(rng, 2).astype(dt),
                f(2, 3),
                Rs,
                ts,
                Rs[::-1].copy(),
                ts[::-1].copy(),
                e(P, dtype=np.float64),
            ],
        ),
        "vsd_errors": (
            _core.vsd_errors,
            [
                (rng.random((10, 12)) * 500).astype(np.float32),
                (rng.random((10, 12)) * 500).astype(np.float32),
                (rng.random((10, 12)) * 500).astype(np.float32),
                intrinsics(rng, None).astype(np.float64),
                15.0,
                100.0,
                np.array([0.05, 0.1, 0.5]),
                e(3, dtype=np.float64),
            ],
        ),
        "rasterize": (
            _core.rasterize,
            [
                f(nv_r, 3),
                rng.integers(0, nv_r, (nf_r, 3)).astype(np.int64),
                np.array([0, nv_r], np.int64),
                np.array([0, nf_r], np.int64),
                rotations(rng, 1),
                np.array([[0.0, 0.0, 40.0]]),
                f(nv_r, 3) * 0 + 0.5,
                f(nv_r, 3),
                np.ones(1, np.uint8),
                intrinsics(rng, None),
                12,
                10,
                0,
                0,
                1.0,
                np.array([0.0, 0, -1]),
                0.3,
                0.7,
                np.zeros(3, np.uint8),
                e(12, 10, 3, dtype=np.uint8),
                e(12, 10, dtype=np.float32),
                e(12, 10, dtype=np.int32),
            ],
        ),
        "set_num_threads": (_core.set_num_threads, [2]),
        "special_polar_forward": (_core.special_polar_forward, [f(B, 3, 3), e(B, 3, 3)]),
        "mask_box_diagonal": (_core.mask_box_diagonal, [rng.random((B, 6, 7)).astype(dt), 0.5, e(B)]),
        "lift_mask_box": (
            _core.lift_mask_box,
            [rotations(rng, B).astype(dt), f(B, 2) + 30, np.abs(f(B)) * 20, Kb, pts, 1000.0, 3, e(B, 3, 3), e(B, 3)],
        ),
        "lift_network_outputs": (
            _core.lift_network_outputs,
            [
                f(B, 3, 3),
                f(B, 2) + 30,
                rng.random((B, 1, 6, 7)).astype(dt),
                Kb.astype(np.float64),
                pts.astype(np.float64),
                0.5,
                1000.0,
                3,
                0.2,
                e(B, 3, 3, dtype=np.float64),
                e(B, 3, 3, dtype=np.float64),
                e(B, 3, dtype=np.float64),
            ],
        ),
    }


CORE_ENTRIES = (
    "mesh_edges",
    "laplacian_csr",
    "csr_largest_eigenvalue",
    "sparse_mm_forward",
    "sparse_mm_backward",
    "cheb_conv_forward",
    "cheb_conv_backward",
    "cheb_conv_forward_output_space",
    "cheb_conv_backward_output_space",
    "procrustes_forward",
    "procrustes_backward",
    "ray_rotation_forward",
    "ray_rotation_backward",
    "project_points",
    "KDTree",
    "CellLists",
    "kdtree_nearest",
    "pose_error_add",
    "pose_error_adi",
    "pose_error_proj",
    "pose_error_mssd",
    "pose_error_mspd",
    "vsd_errors",
    "rasterize",
    "set_num_threads",
    "special_polar_forward",
    "mask_box_diagonal",
    "lift_mask_box",
    "lift_network_outputs",
)
# Loop counts, not sizes: a huge value would only make the call take that long.
NO_HUGE = {("lift_mask_box", 6), ("lift_network_outputs", 7)}


def _mutate_array(data, a: np.ndarray, label: str, others: list):
    how = choose(
        data,
        f"{label} mutation",
        (
            "dtype",
            "grow",
            "shrink",
            "rank",
            "empty",
            "strided",
            "readonly",
            "value",
            "value",
            "value",
            "none",
            "alias",
            "list",
        ),
    )
    if how == "dtype":
        return a.astype(
            choose(
                data, f"{label} new dtype", (np.float32, np.float64, np.int32, np.int64, np.uint8, np.bool_, np.float16)
            )
        )
    if how in ("grow", "shrink") and a.ndim:
        axis = data.draw(st.integers(0, a.ndim - 1), label=f"{label} axis")
        shape = list(a.shape)
        shape[axis] = max(shape[axis] + (1 if how == "grow" else -1), 0)
        return np.resize(a, shape) if a.size else np.zeros(shape, a.dtype)
    if how == "rank":
        return a[None] if choose(data, f"{label} rank", ("add", "drop")) == "add" or a.ndim == 0 else a.reshape(-1)
    if how == "empty":
        return np.zeros((0,) * size(data, 1, 3, f"{label} empty rank"), a.dtype)
    if how == "strided" and a.ndim and a.shape[-1]:
        big = np.zeros(a.shape[:-1] + (2 * a.shape[-1],), a.dtype)
        big[..., ::2] = a
        return big[..., ::2]
    if how == "readonly":
        b = a.copy()
        b.setflags(write=False)
        return b
    if how == "value" and a.size:
        b = a.copy()
        at = data.draw(st.integers(0, a.size - 1), label=f"{label} at")
        if np.issubdtype(a.dtype, np.integer):
            value = choose(data, f"{label} value", (-1, 2**62, -(2**63), 2**63 - 1, 1, a.size, 2**31))
            b.flat[at] = np.array(value).astype(a.dtype)  # wraps around in narrower integer types
        elif np.issubdtype(a.dtype, np.floating):
            b.flat[at] = choose(data, f"{label} value", (np.nan, np.inf, -np.inf, 0.0, 1e300))
        return b
    if how == "none":
        return None
    if how == "alias":
        return choose(data, f"{label} alias of", others)
    if how == "list":
        return a.tolist()
    return a


def _mutate_scalar(data, x, label: str, huge: bool = True):
    big = (2**62, 2**63 - 1, -(2**63)) if huge else (7, -(2**63))
    return choose(data, f"{label} value", (x, -1, 0, *big, float("nan"), float("inf"), 1.5, "3", None))


def _core_case(entry: str):
    def case(data, rec):
        rng = rng_of(data)
        dt = choose(data, "dtype", (np.float64, np.float32))
        fn, args = _core_calls(rng, dt)[entry]
        args = list(args)
        arrays = [a for a in args if isinstance(a, np.ndarray)]
        threads = _core.get_num_threads()
        for _ in range(0 if data.valid_case else size(data, 1, 3, "mutations")):
            i = data.draw(st.integers(0, len(args) - 1), label="argument")
            if isinstance(args[i], np.ndarray):
                args[i] = _mutate_array(data, args[i], f"arg {i}", arrays)
            elif isinstance(args[i], (int, float)):
                args[i] = _mutate_scalar(data, args[i], f"arg {i}", huge=(entry, i) not in NO_HUGE)
            else:
                args[i] = choose(data, f"arg {i} replacement", (None, "tree", *arrays[:1]))
        for i, a in enumerate(args):
            rec.note(f"  arg {i} = {describe(a)}" + (f" {a.ravel()[:8].tolist()}" if isinstance(a, np.ndarray) else ""))
        call_core(rec, fn, *args)
        _core.set_num_threads(threads)

    return case


for _entry in CORE_ENTRIES:
    TARGETS.setdefault("core", {})[f"_core.{_entry}"] = _core_case(_entry)


# ---------------------------------------------------------------- the tests: one child per group

CASES_FILE = Path(__file__).resolve()


@pytest.mark.parametrize("group", ["graph", "ops", "geometry", "metrics", "render", "core"])
def test_fuzz_group_never_crashes_and_only_raises_documented_errors(group, fuzz_group):
    counts = fuzz_group(CASES_FILE, group)
    assert set(counts) == set(TARGETS[group]), "a target ran no case"
    for name, outcomes in counts.items():
        assert outcomes.get("ok", 0) > 0, f"{name}: no case gave a result ({outcomes})"
        assert sum(outcomes.values()) - outcomes.get("ok", 0) > 0, f"{name}: no case was rejected ({outcomes})"


# ---------------------------------------------------------------- regressions found by the fuzzer


@pytest.mark.parametrize("num_vertices", [2**31, 3_000_000_000])
@pytest.mark.parametrize("build", [graph.laplacian, graph.scaled_laplacian])
def test_a_laplacian_larger_than_memory_is_refused_before_allocating(build, num_vertices, monkeypatch):
    # Below the core's int64 limit (3e9 vertices) the arrays were allocated lazily and then written:
    # the OOM killer, not an error. The machine is made small so that the test never allocates.
    monkeypatch.setattr("pymeshpose._checks.physical_memory", lambda: 2**30)
    with pytest.raises(ValueError, match=r"^num_vertices: a Laplacian of \d+ vertices would need .* GiB"):
        build(np.zeros((0, 3), np.int64), num_vertices)


def test_masks_larger_than_memory_are_refused_before_allocating(monkeypatch):
    monkeypatch.setattr("pymeshpose._checks.physical_memory", lambda: 2**30)
    empty = rendering.RenderObject(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.eye(3), np.array([0, 0, 100.0]))
    K = np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]])
    with pytest.raises(ValueError, match=r"^objects: the masks of 100 objects of 8192 x 8192 pixels would need"):
        rendering.render_masks([empty] * 100, K, 8192, 8192)


def test_render_accepts_fortran_ordered_arrays_among_several_objects():
    rng = np.random.default_rng(0)
    K = np.array([[40.0, 0, 8], [0, 40, 8], [0, 0, 1]])
    faces = np.array([[0, 1, 2]], np.int64)
    c_order = rendering.RenderObject(rng.normal(size=(3, 3)), faces, np.eye(3), np.array([0, 0, 30.0]))
    f_order = rendering.RenderObject(np.asfortranarray(c_order.vertices), faces, np.eye(3), np.array([0, 0, 20.0]))
    both = rendering.render([c_order, f_order], K, 16, 16, outputs=("depth",)).depth
    alone = rendering.render(
        rendering.RenderObject(c_order.vertices, faces, np.eye(3), np.array([0, 0, 20.0])),
        K,
        16,
        16,
        outputs=("depth",),
    ).depth
    assert (alone > 0).any()
    np.testing.assert_array_equal(both[alone > 0], alone[alone > 0])


@pytest.mark.parametrize("crow", [[0], [0, 0, 1, 1]])
def test_a_csr_matrix_whose_crow_indices_disagree_with_its_shape_is_named(crow):
    # built with check_invariants=False, as a user can; the error named the core's output buffer
    a = torch.sparse_csr_tensor(
        torch.tensor(crow),
        torch.tensor([0][: crow[-1]]),
        torch.ones(crow[-1], dtype=F64),
        size=(2, 3),
        check_invariants=False,
    )
    with pytest.raises(ValueError, match=r"^a: expected crow_indices of length 3 \(rows \+ 1\), got"):
        ops.sparse_mm(a, torch.ones(3, 2, dtype=F64))


def test_lift_from_mask_box_takes_non_contiguous_rotations_and_names_missing_points():
    rng = np.random.default_rng(0)
    R_allo = torch.from_numpy(rotations(rng, 2)).mT  # a transposed view: torch.empty_like kept its strides
    uv = torch.tensor([[30.0, 20.0], [10.0, 40.0]], dtype=F64)
    box = torch.tensor([40.0, 25.0], dtype=F64)
    K = torch.from_numpy(intrinsics(rng, None))
    points = torch.from_numpy(rng.normal(size=(20, 3)) * 20)
    R, t = _lifting.lift_from_mask_box(R_allo, uv, box, K, points)
    R_ref, t_ref = _lifting._lift_from_mask_box_torch(R_allo, uv, box, K, points, 1000.0, 3)
    allclose(R, R_ref, 1e-9, "R")
    allclose(t, t_ref, 1e-6, "t")
    with pytest.raises(ValueError, match=r"^points: expected at least one model point"):
        _lifting.lift_from_mask_box(R_allo, uv, box, K, points[:0])


def test_mask_box_diagonal_of_masks_without_pixels_is_zero_on_both_paths():
    empty = torch.zeros(2, 0, 5)
    assert _lifting.mask_box_diagonal(empty).tolist() == [0.0, 0.0]
    assert _lifting._mask_box_diagonal_torch(empty, 0.5).tolist() == [0.0, 0.0]
