"""Pose error metrics, with the BOP toolkit's definitions (``bop_toolkit_lib/pose_error.py``).

A pose (R, t) maps model to camera, ``x_cam = R @ x_model + t`` (millimetres). With model points
x_i, i = 1..N (mm, model frame):

    add(gt, est)  = mean_i || (R_est x_i + t_est) - (R_gt x_i + t_gt) ||                       [mm]
    adi(gt, est)  = mean_i min_j || (R_gt x_i + t_gt) - (R_est x_j + t_est) ||                  [mm]
    proj2d        = mean_i || pi(K, R_est x_i + t_est) - pi(K, R_gt x_i + t_gt) ||              [px]
    mssd          = min_s max_i || (R_est x_i + t_est) - (R_gt S x_i + t_gt) ||                 [mm]
    mspd          = min_s max_i || pi(K, R_est x_i + t_est) - pi(K, R_gt S x_i + t_gt) ||       [px]
    pi(K, X)      = (fx X_x / X_z + s X_y / X_z + cx,  fy X_y / X_z + cy)
                    for K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]

(ADD and ADI of Hinterstoisser et al., ACCV'12; the 2D projection error of Brachmann et al.,
CVPR'16; MSSD and MSPD, over the object's symmetry transforms S, of the BOP challenge, Hodan et
al., ECCVW'20.) ADI is ADD with each ground-truth point matched to its nearest estimated point, for
objects with indistinguishable views; ADI <= ADD always.

Every function takes one pose, R (3, 3) and t (3,) (or the BOP toolkit's (3, 1)), or a batch of P
poses, R (P, 3, 3) and t (P, 3) (or (P, 3, 1)); a single pose among batched arguments is repeated
for the whole batch. Arrays are numpy arrays or torch tensors (read on the CPU; a tensor on another
device is copied to the host), float32 or float64, all of one dtype (that of ``points``): no cast
happens behind your back. Computation runs in the C++ core, threaded over poses and points
(``pymeshpose.set_num_threads``); each pose's N terms are summed in float64, so the result does not
depend on the thread count or on the batch. Results: a Python float for one pose, else a (P,)
float64 numpy array (P = 0 gives an empty array).

``points`` is an (N, 3) array or a :class:`ModelIndex`. adi needs a nearest-neighbour index over the
model: build a ModelIndex once per object and pass it for every call; an array works too (its index
is cached by content, for the 8 most recently used models).
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from typing import Union

import numpy as np
import torch

from pymeshpose import _core
from pymeshpose._checks import check_pinhole
from pymeshpose.metrics.geodesic import geodesic_angle

ArrayLike = Union[np.ndarray, torch.Tensor]

_FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
# adi's search in the estimate's model frame is exact for a rigid R_est; this bounds how far from
# orthonormal it may be (max |R^T R - I|), well above float32 round-off.
ROTATION_TOLERANCE = 1e-4


def _to_numpy(x, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    if isinstance(x, np.ndarray):
        return x
    raise TypeError(f"{name}: expected a numpy array or a torch.Tensor, got {type(x).__name__}")


def _fmt(shape) -> str:
    return "(" + ", ".join(str(d) for d in shape) + ("," if len(shape) == 1 else "") + ")"


def _float_array(x, name: str, dtype: np.dtype | None = None, dtype_of: str = "points") -> np.ndarray:
    a = _to_numpy(x, name)
    if a.dtype not in _FLOAT_DTYPES:
        raise TypeError(f"{name}: expected dtype float32 or float64, got {a.dtype}")
    if dtype is not None and a.dtype != dtype:
        raise TypeError(f"{name}: expected dtype {dtype} (that of {dtype_of}), got {a.dtype}")
    return a


def _check_finite(a: np.ndarray, name: str) -> None:
    if a.size and not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite values, got NaN or inf")


def _points_array(points, name: str = "points") -> np.ndarray:
    a = _float_array(points, name)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3), got {_fmt(a.shape)}")
    if a.shape[0] == 0:
        raise ValueError(f"{name}: expected at least one point, got shape (0, 3)")
    _check_finite(a, name)
    return np.ascontiguousarray(a)


class ModelIndex:
    """Exact nearest-neighbour index over an object model's points, built once, reused for every pose.

    A KD-tree in the C++ core (median splits, so duplicate points and N = 1 are fine); queries are
    exact, threaded and run without the GIL. Picklable (rebuilt from the points).

    For :func:`adi` it also keeps a grid over the model (cells of about three point spacings)
    whose cells get, on demand, the list of the only points that can be nearest to a query in
    them: a query is then one scan of about ten points instead of a tree search. A cell gets its
    list once 8 queries have reached it, counted over all the evaluations with this index, so a
    one-off pose costs what the tree costs, and a large or repeated evaluation builds what it
    uses (about 1.3 MiB for the LM-O ape with 5000 points and 1000 poses; at most 8 MiB of cells
    and 32 MiB of lists, beyond which queries use the tree). Safe to share between threads.

    Args:
        points: (N, 3) float32 or float64, mm, model frame; N >= 1, finite. Copied.

    Attributes:
        points: (N, 3) read-only numpy copy of the points, in their dtype.
        dtype: the points' numpy dtype; queries and poses must have it too.
    """

    def __init__(self, points: ArrayLike):
        pts = np.array(_points_array(points), copy=True, order="C")
        pts.setflags(write=False)
        self.points = pts
        self.dtype = pts.dtype
        self._tree = (_core.KDTree64 if pts.dtype == np.float64 else _core.KDTree32)(pts)
        # adi's candidate lists, filled by the evaluations that use them (see cell_lists.hpp).
        self._cells = (_core.CellLists64 if pts.dtype == np.float64 else _core.CellLists32)(self._tree)

    def __len__(self) -> int:
        return self.points.shape[0]

    def __repr__(self) -> str:
        return f"ModelIndex(N={len(self)}, dtype={self.dtype})"

    def __reduce__(self):
        return (ModelIndex, (self.points,))

    def query(self, queries: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Nearest model point of every query point.

        Args:
            queries: (Q, 3), the index's dtype, finite, model frame (mm).

        Returns:
            distances: (Q,) numpy array of the index's dtype, mm, Euclidean distance to the nearest
                point. indices: (Q,) int64, its row in ``points`` (one of them if several are
                equally near).
        """
        q = _float_array(queries, "queries", self.dtype, "the index")
        if q.ndim != 2 or q.shape[1] != 3:
            raise ValueError(f"queries: expected shape (Q, 3), got {_fmt(q.shape)}")
        _check_finite(q, "queries")
        q = np.ascontiguousarray(q)
        dist = np.empty(q.shape[0], dtype=self.dtype)
        index = np.empty(q.shape[0], dtype=np.int64)
        _core.kdtree_nearest(self._tree, q, dist, index)
        return dist, index


_CACHE_SIZE = 8
_cache: OrderedDict = OrderedDict()
_cache_lock = threading.Lock()


def _model_index(points) -> ModelIndex:
    """The ModelIndex of ``points``: itself, or a cached one keyed by the array's content."""
    if isinstance(points, ModelIndex):
        return points
    pts = _points_array(points)
    # Hashing is ~10x cheaper than building the tree, and a content key stays right if the caller
    # modifies the array between calls.
    key = (pts.dtype.str, pts.shape, hashlib.blake2b(memoryview(pts).cast("B"), digest_size=16).digest())
    with _cache_lock:
        index = _cache.get(key)
        if index is not None:
            _cache.move_to_end(key)
            return index
    index = ModelIndex(pts)
    with _cache_lock:
        _cache[key] = index
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return index


def _points_of(points) -> np.ndarray:
    return points.points if isinstance(points, ModelIndex) else _points_array(points)


def _batch(
    x: np.ndarray, name: str, tail: tuple[int, ...], alt_tail: tuple[int, ...] | None
) -> tuple[np.ndarray | None, int | None]:
    """Returns (array with a batch dimension, P) or (single item, None)."""
    if x.shape == tail or (alt_tail is not None and x.shape == alt_tail):
        return x.reshape(tail), None
    if x.ndim >= 1 and (x.shape[1:] == tail or (alt_tail is not None and x.shape[1:] == alt_tail)):
        return x.reshape((x.shape[0],) + tail), x.shape[0]
    if alt_tail is None:
        expected = f"{_fmt(tail)} or (P, {', '.join(map(str, tail))})"
    else:
        expected = (
            f"{_fmt(tail)}, {_fmt(alt_tail)}, (P, {', '.join(map(str, tail))}) or (P, {', '.join(map(str, alt_tail))})"
        )
    raise ValueError(f"{name}: expected shape {expected}, got {_fmt(x.shape)}")


def _broadcast(
    named: dict[str, tuple[np.ndarray, tuple[int, ...], tuple[int, ...] | None]],
) -> tuple[list[np.ndarray], bool]:
    """Brings every argument to a common batch (P, ...); returns the arrays and whether all were single."""
    items, count, first = [], None, None
    for name, (a, tail, alt) in named.items():
        b, p = _batch(a, name, tail, alt)
        if p is not None:
            if count is None:
                count, first = p, name
            elif p != count:
                raise ValueError(f"{name}: expected P = {count} poses (that of {first}), got {p}")
        items.append((b, p))
    single = count is None
    n = 1 if single else count
    out = [np.ascontiguousarray(b if p is not None else np.broadcast_to(b, (n,) + b.shape)) for b, p in items]
    return out, single


def _poses(dtype, R_gt, t_gt, R_est, t_est, **extra):
    arrays = {}
    for name, x in (("R_gt", R_gt), ("t_gt", t_gt), ("R_est", R_est), ("t_est", t_est)):
        arrays[name] = _float_array(x, name, dtype)
    named = {
        "R_gt": (arrays["R_gt"], (3, 3), None),
        "t_gt": (arrays["t_gt"], (3,), (3, 1)),
        "R_est": (arrays["R_est"], (3, 3), None),
        "t_est": (arrays["t_est"], (3,), (3, 1)),
    }
    for name, x in extra.items():
        named[name] = (_float_array(x, name, dtype), (3, 3), None)
    out, single = _broadcast(named)
    for name, a in zip(named, out):
        _check_finite(a, name)
    return out, single


def _result(out: np.ndarray, single: bool):
    return float(out[0]) if single else out


def add(points, R_gt: ArrayLike, t_gt: ArrayLike, R_est: ArrayLike, t_est: ArrayLike):
    """Average distance of model points, ADD [mm] (BOP toolkit ``add``).

    ``add = mean_i || (R_est x_i + t_est) - (R_gt x_i + t_gt) ||``.

    Args:
        points: (N, 3) float array, mm, model frame, or a :class:`ModelIndex`.
        R_gt: (3, 3) or (P, 3, 3) ground-truth rotation(s), model to camera.
        t_gt: (3,) or (P, 3) ground-truth translation(s), mm, camera frame ((3, 1) forms accepted).
        R_est: (3, 3) or (P, 3, 3) estimated rotation(s).
        t_est: (3,) or (P, 3) estimated translation(s), mm.

    Returns:
        float for one pose, else (P,) float64 numpy array; mm.
    """
    pts = _points_of(points)
    (Rg, tg, Re, te), single = _poses(pts.dtype, R_gt, t_gt, R_est, t_est)
    out = np.empty(Rg.shape[0], dtype=np.float64)
    _core.pose_error_add(pts, Rg, tg, Re, te, out)
    return _result(out, single)


def adi(points, R_gt: ArrayLike, t_gt: ArrayLike, R_est: ArrayLike, t_est: ArrayLike):
    """Average distance to the nearest model point, ADI or ADD-S [mm] (BOP toolkit ``adi``).

    ``adi = mean_i min_j || (R_gt x_i + t_gt) - (R_est x_j + t_est) ||``: each point in the
    ground-truth pose is matched to the nearest point in the estimated pose.

    The nearest estimated point to y_i = R_gt x_i + t_gt is R_est x_j + t_est with x_j the model point
    nearest to R_est^T (y_i - t_est), since a rigid transform preserves distances: one index over
    the model (a :class:`ModelIndex`: its grid of candidate lists, else its KD-tree) serves every
    pose, where the BOP toolkit builds a tree over the transformed model at every call. Pass the
    same ``ModelIndex`` (or the same array: indexes are cached by content) to every call, so the
    lists built by one evaluation serve the next. The matched distance is then evaluated as
    written, in the camera frame. Equal to the BOP toolkit's value up to float round-off (about
    1e-15 relative in float64).

    Args:
        points: a :class:`ModelIndex` (build it once per object), or (N, 3) float array, mm, model frame.
        R_gt: (3, 3) or (P, 3, 3) ground-truth rotation(s), model to camera.
        t_gt: (3,) or (P, 3) ground-truth translation(s), mm, camera frame ((3, 1) forms accepted).
        R_est: (3, 3) or (P, 3, 3) estimated rotation(s); must be orthonormal to
            ``ROTATION_TOLERANCE`` (max |R^T R - I|), else ValueError.
        t_est: (3,) or (P, 3) estimated translation(s), mm.

    Returns:
        float for one pose, else (P,) float64 numpy array; mm.
    """
    index = _model_index(points)
    (Rg, tg, Re, te), single = _poses(index.dtype, R_gt, t_gt, R_est, t_est)
    if Re.shape[0]:
        deviation = np.abs(np.swapaxes(Re, 1, 2).astype(np.float64) @ Re - np.eye(3)).max(axis=(1, 2))
        worst = int(np.argmax(deviation))
        if deviation[worst] > ROTATION_TOLERANCE:
            raise ValueError(
                f"R_est: expected rotation matrices (max |R^T R - I| <= {ROTATION_TOLERANCE:g}), "
                f"got {deviation[worst]:.3g} for pose {worst}"
            )
    out = np.empty(Rg.shape[0], dtype=np.float64)
    _core.pose_error_adi(index._cells, Rg, tg, Re, te, out)
    return _result(out, single)


def add_s(points, R_gt: ArrayLike, t_gt: ArrayLike, R_est: ArrayLike, t_est: ArrayLike, symmetric: bool):
    """ADD(-S) [mm]: :func:`adi` for a symmetric object, :func:`add` otherwise (LINEMOD protocol).

    Args: as :func:`add`, plus ``symmetric`` (bool): whether the object has indistinguishable views
    (in LM-O: eggbox, obj 10, and glue, obj 11).
    """
    if not isinstance(symmetric, (bool, np.bool_)):
        raise TypeError(f"symmetric: expected a bool, got {type(symmetric).__name__}")
    return (adi if symmetric else add)(points, R_gt, t_gt, R_est, t_est)


def proj2d(points, K: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, R_est: ArrayLike, t_est: ArrayLike):
    """Average 2D distance between the projections of the model points, [px] (BOP toolkit ``proj``).

    ``proj2d = mean_i || pi(K, R_est x_i + t_est) - pi(K, R_gt x_i + t_gt) ||`` with the pinhole
    projection ``u = fx x/z + s y/z + cx, v = fy y/z + cy`` (OpenCV/BOP pixel coordinates).

    Points behind the camera (z < 0) are projected as the BOP toolkit projects them (through the
    centre, mirrored); a pose for which some model point lies on the camera plane (z = 0) under
    either pose has no projection error: its result is ``inf`` (never within any threshold).

    Args:
        points: (N, 3) float array, mm, model frame, or a :class:`ModelIndex`.
        K: (3, 3) or (P, 3, 3) intrinsic matrix (px), last row (0, 0, 1), non-singular.
        R_gt, t_gt, R_est, t_est: as in :func:`add`.

    Returns:
        float for one pose, else (P,) float64 numpy array; px.
    """
    pts = _points_of(points)
    (Rg, tg, Re, te, Kb), single = _poses(pts.dtype, R_gt, t_gt, R_est, t_est, K=K)
    check_pinhole(Kb, batched=True)
    out = np.empty(Rg.shape[0], dtype=np.float64)
    _core.pose_error_proj(pts, Kb, Rg, tg, Re, te, out)
    return _result(out, single)


def _symmetries(symmetries, dtype) -> tuple[np.ndarray, np.ndarray]:
    """(S, 4, 4) transforms (or None: the identity alone) -> contiguous (S, 3, 3) rotations, (S, 3) mm."""
    if symmetries is None:
        return np.eye(3, dtype=dtype)[None].copy(), np.zeros((1, 3), dtype=dtype)
    a = _float_array(symmetries, "symmetries")
    if a.ndim != 3 or a.shape[1:] != (4, 4) or a.shape[0] == 0:
        raise ValueError(f"symmetries: expected shape (S, 4, 4) with S >= 1, got {_fmt(a.shape)}")
    _check_finite(a, "symmetries")
    a = a.astype(dtype, copy=False)
    return np.ascontiguousarray(a[:, :3, :3]), np.ascontiguousarray(a[:, :3, 3])


def mssd(points, R_gt: ArrayLike, t_gt: ArrayLike, R_est: ArrayLike, t_est: ArrayLike, symmetries=None):
    """Maximum symmetry-aware surface distance, MSSD [mm] (BOP toolkit ``mssd``, BOP19's error).

    ``mssd = min_s max_i || (R_est x_i + t_est) - (R_gt (S_R x_i + S_t) + t_gt) ||`` over the
    object's symmetry transforms S = (S_R, S_t): the largest deviation of any model point, for
    the ground-truth pose nearest the estimate among those that look the same.

    Args:
        points: (N, 3) float array, mm, model frame (BOP scores the ``models_eval`` vertices), or a
            :class:`ModelIndex`.
        R_gt, t_gt, R_est, t_est: as in :func:`add`.
        symmetries: (S, 4, 4) transforms, identity included, mm
            (:func:`pymeshpose.data.objects.symmetry_transforms`, or ``ObjectModel.symmetries``);
            None: none (the identity alone; MSSD is then the largest point distance of ADD).
            Cast to the points' dtype.

    Returns:
        float for one pose, else (P,) float64 numpy array; mm.
    """
    pts = _points_of(points)
    sym_R, sym_t = _symmetries(symmetries, pts.dtype)
    (Rg, tg, Re, te), single = _poses(pts.dtype, R_gt, t_gt, R_est, t_est)
    out = np.empty(Rg.shape[0], dtype=np.float64)
    _core.pose_error_mssd(pts, sym_R, sym_t, Rg, tg, Re, te, out)
    return _result(out, single)


def mspd(points, K: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, R_est: ArrayLike, t_est: ArrayLike, symmetries=None):
    """Maximum symmetry-aware projection distance, MSPD [px] (BOP toolkit ``mspd``, BOP19's error).

    ``mspd = min_s max_i || pi(K, R_est x_i + t_est) - pi(K, R_gt (S_R x_i + S_t) + t_gt) ||``,
    with the projection of :func:`proj2d`. Points behind the camera are projected as the toolkit
    projects them (through the centre, mirrored); a pose with a point on the camera plane (z = 0)
    gives ``inf``.

    Args:
        points, symmetries: as in :func:`mssd`. K: as in :func:`proj2d`.
        R_gt, t_gt, R_est, t_est: as in :func:`add`.

    Returns:
        float for one pose, else (P,) float64 numpy array; px.
    """
    pts = _points_of(points)
    sym_R, sym_t = _symmetries(symmetries, pts.dtype)
    (Rg, tg, Re, te, Kb), single = _poses(pts.dtype, R_gt, t_gt, R_est, t_est, K=K)
    check_pinhole(Kb, batched=True)
    out = np.empty(Rg.shape[0], dtype=np.float64)
    _core.pose_error_mspd(pts, Kb, sym_R, sym_t, Rg, tg, Re, te, out)
    return _result(out, single)


def rotation_error_deg(R_gt: ArrayLike, R_est: ArrayLike):
    """Angle of the rotation that takes R_gt to R_est [deg] (BOP toolkit ``re``).

    ``e = arccos((trace(R_est R_gt^T) - 1) / 2)``, in [0, 180]; evaluated by
    :func:`pymeshpose.metrics.geodesic.geodesic_angle` of ``R_est R_gt^T``, which is accurate for
    small angles too (arccos loses half the digits near 0).

    Args:
        R_gt, R_est: (3, 3) or (P, 3, 3) rotations, float32 or float64 (computed in float64).

    Returns:
        float for one pair, else (P,) float64 numpy array; degrees.
    """
    (Rg, Re), single = _broadcast(
        {
            "R_gt": (_float_array(R_gt, "R_gt").astype(np.float64), (3, 3), None),
            "R_est": (_float_array(R_est, "R_est").astype(np.float64), (3, 3), None),
        }
    )
    _check_finite(Rg, "R_gt")
    _check_finite(Re, "R_est")
    angle = geodesic_angle(Re @ np.swapaxes(Rg, 1, 2), lambda v: np.linalg.norm(v, axis=-1))
    return _result(np.degrees(angle), single)


def translation_error_mm(t_gt: ArrayLike, t_est: ArrayLike):
    """Euclidean distance between the translations, ``|| t_est - t_gt ||`` [mm] (BOP toolkit ``te``).

    Args:
        t_gt, t_est: (3,) or (P, 3) (or (3, 1), (P, 3, 1)), mm, camera frame; float32 or float64
            (computed in float64).

    Returns:
        float for one pair, else (P,) float64 numpy array; mm.
    """
    (tg, te), single = _broadcast(
        {
            "t_gt": (_float_array(t_gt, "t_gt").astype(np.float64), (3,), (3, 1)),
            "t_est": (_float_array(t_est, "t_est").astype(np.float64), (3,), (3, 1)),
        }
    )
    _check_finite(tg, "t_gt")
    _check_finite(te, "t_est")
    return _result(np.linalg.norm(te - tg, axis=1), single)
