"""Mesh hierarchy for the GraphCNN: an object's mesh decimated to a few levels, with the operators
that move per-vertex features between levels, and each level's scaled graph Laplacian.

Levels are ordered finest first: level 0 is the output mesh (what the GraphCNN reconstructs, ~1000
vertices by default), level l + 1 has ``factor`` (4) times fewer vertices than level l. Every level stays
in the object's model frame and unit (mm): quadric decimation moves vertices within the surface's
neighbourhood only, without any normalisation.

Up-sampling (Ranjan et al., "Generating 3D faces using convolutional mesh autoencoders", COMA, 2018):
each vertex p of level l is projected onto the closest point of the level l + 1 surface, in triangle
(a, b, c) with barycentric weights (w_a, w_b, w_c), w >= 0, sum 1; then

    x_l = U_l x_{l+1},   U_l[p, a] = w_a, U_l[p, b] = w_b, U_l[p, c] = w_c   (U_l: (V_l, V_{l+1}))

so U_l applied to the level l + 1 vertices gives the projections of the level l vertices. Down-sampling
takes each coarse vertex's value from the nearest fine vertex: D_l[q, nearest(q)] = 1 (D_l: (V_{l+1}, V_l)).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from pymeshpose._io import atomic_write_bytes

__all__ = [
    "MeshHierarchy",
    "build_mesh_hierarchy",
    "clean_mesh",
    "decimate",
    "closest_points_on_mesh",
    "mesh_hash",
    "default_cache_dir",
    "DEFAULT_NUM_VERTICES",
]

#: Vertices of the output mesh. The GraphCNN's cost and the Procrustes fit grow linearly with it. At ~1000
#: the full LM-O meshes lie on average 0.05% of the diameter (at most 0.9%) from the decimated surface and
#: the bboxes agree within 0.5% of it, far below pose-error thresholds (ADD: 10% of the diameter), while
#: the GraphCNN stays small enough for a CPU.
DEFAULT_NUM_VERTICES = 1000

_FORMAT = 1  # bump when the cache layout or the construction changes
# A face is degenerate below this area, as a fraction of the squared bbox diagonal: exactly collinear
# corners leave ~1e-17 of rounding, a real triangle of a 1000-vertex mesh has ~1e-4.
_DEGENERATE_AREA = 1e-14


def _csr(crow: np.ndarray, col: np.ndarray, val: np.ndarray, shape: tuple[int, int]) -> torch.Tensor:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return torch.sparse_csr_tensor(
            torch.from_numpy(np.ascontiguousarray(crow, dtype=np.int64)),
            torch.from_numpy(np.ascontiguousarray(col, dtype=np.int64)),
            torch.from_numpy(np.ascontiguousarray(val, dtype=np.float64)),
            size=shape,
            check_invariants=True,
        )


def mesh_hash(vertices: np.ndarray, faces: np.ndarray) -> str:
    """SHA-256 (hex) of a mesh's content: shapes, vertices as little-endian float64, faces as int64."""
    v = np.ascontiguousarray(np.asarray(vertices, dtype="<f8"))
    f = np.ascontiguousarray(np.asarray(faces, dtype="<i8"))
    h = hashlib.sha256()
    h.update(f"{v.shape}{f.shape}".encode())
    h.update(v.tobytes())
    h.update(f.tobytes())
    return h.hexdigest()


def default_cache_dir() -> Path:
    """``$PYMESHPOSE_CACHE_DIR``, else ``$XDG_CACHE_HOME/pymeshpose``, else ``~/.cache/pymeshpose``."""
    if os.environ.get("PYMESHPOSE_CACHE_DIR"):
        return Path(os.environ["PYMESHPOSE_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pymeshpose"


def _as_mesh(vertices, faces, name: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    if isinstance(vertices, torch.Tensor):
        vertices = vertices.detach().cpu().numpy()
    if isinstance(faces, torch.Tensor):
        faces = faces.detach().cpu().numpy()
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or not np.issubdtype(v.dtype, np.floating):
        raise ValueError(f"{name}: vertices: expected a float array of shape (V, 3), got {v.dtype} {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{name}: faces: expected an integer array of shape (F, 3), got {f.dtype} {f.shape}")
    if len(f) == 0:
        raise ValueError(f"{name}: the mesh has no faces")
    if not np.isfinite(v).all():
        raise ValueError(f"{name}: vertices: expected finite values, got NaN or inf")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{name}: faces: expected indices in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    return v.astype(np.float64), f.astype(np.int64)


def clean_mesh(
    vertices: np.ndarray, faces: np.ndarray, repair: bool = True, source: str = "mesh"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, int]]:
    """Merges duplicate vertices, drops degenerate faces, then unreferenced vertices.

    Duplicates are vertices with identical coordinates (the first occurrence is kept, order preserved);
    a face is degenerate when two of its indices coincide or its area is below 1e-14 of the squared
    bounding-box diagonal. A mesh with none of these comes back unchanged.

    Args:
        vertices: (V, 3) float64. faces: (F, 3) int64 indices in [0, V).
        repair: False raises ValueError (naming ``source`` and the count) instead of repairing.
        source: name used in messages.

    Returns:
        vertices (V', 3), faces (F', 3), kept (V',) int64 index of each output vertex in the input (to
        carry per-vertex attributes), counts {"merged_vertices", "degenerate_faces", "unreferenced_vertices"}.
    """
    v, f = vertices, faces
    kept = np.arange(len(v))
    counts = {"merged_vertices": 0, "degenerate_faces": 0, "unreferenced_vertices": 0}
    uniq, first, inverse = np.unique(v, axis=0, return_index=True, return_inverse=True)
    if len(uniq) < len(v):
        counts["merged_vertices"] = len(v) - len(uniq)
        if not repair:
            raise ValueError(f"{source}: {counts['merged_vertices']} duplicate vertices (identical coordinates)")
        order = np.argsort(first, kind="stable")  # unique rows in order of first occurrence
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        f = rank[inverse.reshape(-1)[f]]
        kept = first[order]
        v = v[kept]
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    diag2 = float(np.sum((v.max(axis=0) - v.min(axis=0)) ** 2))
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    degenerate = repeated | (area2 <= 2.0 * _DEGENERATE_AREA * diag2)
    if degenerate.any():
        counts["degenerate_faces"] = int(degenerate.sum())
        if not repair:
            raise ValueError(
                f"{source}: {counts['degenerate_faces']} degenerate faces (repeated vertex or zero "
                f"area), first: face {int(np.flatnonzero(degenerate)[0])}"
            )
        f = f[~degenerate]
        if len(f) == 0:
            raise ValueError(f"{source}: every face is degenerate (zero area); a triangle mesh is needed")
    used = np.zeros(len(v), dtype=bool)
    used[f.reshape(-1)] = True
    if not used.all():
        counts["unreferenced_vertices"] = int((~used).sum())
        if not repair:
            raise ValueError(f"{source}: {counts['unreferenced_vertices']} vertices are used by no face")
        f = (np.cumsum(used) - 1)[f]
        v, kept = v[used], kept[used]
    return v, f, kept, counts


def decimate(vertices: np.ndarray, faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric-error decimation (``fast_simplification``) to about ``num_vertices`` vertices.

    fast_simplification targets a face count; the ratio F / V of the input sets the first target, and one
    corrected second pass is made when the vertex count misses by more than 2%. The count can stay above
    the target where every further collapse would fold faces (a 64 x 64 capsule stops at 135 vertices when
    asked for 120). The output is cleaned
    (:func:`clean_mesh`). A mesh with at most ``num_vertices`` vertices is returned cleaned, not decimated.

    Args:
        vertices: (V, 3) float, mm. faces: (F, 3) int.
        num_vertices: target vertex count, >= 4.

    Returns:
        vertices (V', 3) float64 in the input's frame and unit, faces (F', 3) int64.
    """
    import fast_simplification

    v, f = _as_mesh(vertices, faces)
    if not isinstance(num_vertices, (int, np.integer)) or num_vertices < 4:
        raise ValueError(f"num_vertices: expected an integer >= 4, got {num_vertices!r}")
    v, f, _, _ = clean_mesh(v, f)
    if len(v) <= num_vertices:
        return v, f
    best = None
    target_faces = num_vertices * len(f) / len(v)
    for _ in range(2):
        count = int(min(max(round(target_faces), 4), len(f) - 1))
        dv, df = fast_simplification.simplify(v, f, target_count=count)
        dv, df, _, _ = clean_mesh(np.asarray(dv, dtype=np.float64), np.asarray(df, dtype=np.int64))
        if best is None or abs(len(dv) - num_vertices) < abs(len(best[0]) - num_vertices):
            best = (dv, df)
        if abs(len(dv) - num_vertices) <= 0.02 * num_vertices:
            break
        target_faces = count * num_vertices / len(dv)
    return best


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric weights (..., 3) of the closest point to p on triangle (a, b, c) (all broadcast (..., 3)).

    The Voronoi-region case analysis of Ericson, "Real-Time Collision Detection" (2005), 5.1.5.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    vc, vb, va = d1 * d4 - d3 * d2, d5 * d2 - d1 * d6, d3 * d6 - d5 * d4

    def ratio(num, den):
        return np.divide(num, den, out=np.zeros_like(num), where=den != 0)

    one, zero = np.ones_like(d1), np.zeros_like(d1)
    v_ab = ratio(d1, d1 - d3)
    w_ac = ratio(d2, d2 - d6)
    w_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    den = va + vb + vc
    v_in, w_in = ratio(vb, den), ratio(vc, den)
    conds = [
        (d1 <= 0) & (d2 <= 0),  # vertex a
        (d3 >= 0) & (d4 <= d3),  # vertex b
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),  # edge ab
        (d6 >= 0) & (d5 <= d6),  # vertex c
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),  # edge ac
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),  # edge bc
    ]
    wb = np.select(conds, [zero, one, v_ab, zero, zero, 1 - w_bc], v_in)
    wc = np.select(conds, [zero, zero, zero, one, w_ac, w_bc], w_in)
    return np.stack([1.0 - wb - wc, wb, wc], axis=-1)


def closest_points_on_mesh(
    points: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each point, the closest point on a triangle mesh's surface.

    Exhaustive over the triangles (blocks of points x all triangles, vectorised): O(N F), fine for the
    hierarchy's sizes (1000 x 500 pairs by default); ties go to the lowest face index.

    Args:
        points: (N, 3) float. vertices: (V, 3) float. faces: (F, 3) int.

    Returns:
        closest (N, 3) float64 points on the surface, face (N,) int64 index of their triangle, and
        barycentric (N, 3) float64 weights of the triangle's corners (>= 0, sum 1):
        closest = sum_k barycentric[:, k] * vertices[faces[face, k]].
    """
    P = np.asarray(points, dtype=np.float64)
    v, f = _as_mesh(vertices, faces)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), got {P.shape}")
    tri = v[f]  # (F, 3, 3)
    a, b, c = tri[None, :, 0], tri[None, :, 1], tri[None, :, 2]
    face = np.empty(len(P), dtype=np.int64)
    bary = np.empty((len(P), 3))
    block = max(1, 200_000 // len(f))
    for s in range(0, len(P), block):
        p = P[s : s + block, None, :]
        w = _closest_on_triangles(p, a, b, c)  # (n, F, 3)
        q = w[..., 0:1] * a + w[..., 1:2] * b + w[..., 2:3] * c
        k = np.argmin(((q - p) ** 2).sum(-1), axis=1)
        face[s : s + block] = k
        bary[s : s + block] = w[np.arange(len(k)), k]
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(axis=1, keepdims=True)
    closest = np.einsum("nk,nkd->nd", bary, tri[face])
    return closest, face, bary


def _nearest(points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Index of the nearest target of each point (exhaustive, in blocks; ties to the lowest index)."""
    out = np.empty(len(points), dtype=np.int64)
    t2 = np.einsum("ij,ij->i", targets, targets)
    block = max(1, 2_000_000 // len(targets))
    for s in range(0, len(points), block):
        p = points[s : s + block]
        out[s : s + block] = np.argmin(t2[None, :] - 2.0 * p @ targets.T, axis=1)
    return out


@dataclass(frozen=True, eq=False)
class MeshHierarchy:
    """The levels of a decimated object mesh, finest (level 0, the output mesh) first.

    Attributes:
        vertices: per level (V_l, 3) float tensor, mm, model frame.
        faces: per level (F_l, 3) int64 tensor.
        laplacians: per level the scaled Laplacian, sparse CSR (V_l, V_l)
            (:func:`pymeshpose.graph.scaled_laplacian`).
        upsample: per l in [0, L-1) the CSR (V_l, V_{l+1}) matrix U_l (3 stored entries per row, the
            barycentric weights; an entry is 0 when the projection lies on an edge or vertex; rows sum to 1).
        downsample: per l in [0, L-1) the CSR (V_{l+1}, V_l) matrix D_l (one 1 per row).
        key: the cache key (hash of the source mesh's content and the settings).
        settings: {"num_vertices", "num_levels", "factor"} it was built with.
    """

    vertices: tuple[torch.Tensor, ...]
    faces: tuple[torch.Tensor, ...]
    laplacians: tuple[torch.Tensor, ...]
    upsample: tuple[torch.Tensor, ...]
    downsample: tuple[torch.Tensor, ...]
    key: str
    settings: dict = field(default_factory=dict)

    @property
    def num_levels(self) -> int:
        return len(self.vertices)

    @property
    def num_vertices(self) -> tuple[int, ...]:
        """Vertex count per level, finest first."""
        return tuple(int(v.shape[0]) for v in self.vertices)

    @property
    def device(self) -> torch.device:
        return self.vertices[0].device

    def to(self, device=None, dtype: torch.dtype | None = None) -> "MeshHierarchy":
        """A copy with every tensor on ``device`` and the float ones (vertices, Laplacians, up/down-sampling)
        in ``dtype`` (None keeps them); faces stay int64."""

        def conv(x):
            return x.to(device=device, dtype=dtype) if dtype is not None else x.to(device=device)

        return MeshHierarchy(
            vertices=tuple(conv(v) for v in self.vertices),
            faces=tuple(f.to(device=device) for f in self.faces),
            laplacians=tuple(conv(x) for x in self.laplacians),
            upsample=tuple(conv(x) for x in self.upsample),
            downsample=tuple(conv(x) for x in self.downsample),
            key=self.key,
            settings=dict(self.settings),
        )

    # -- (de)serialisation ----------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The hierarchy as named numpy arrays (what :meth:`save` writes; :meth:`from_arrays` reads them):
        format, key, settings (0-d), num_levels, per level l vertices_l (V_l, 3) float64 mm and
        faces_l (F_l, 3) int64, per l < L - 1 up_cols_l / up_weights_l (V_l, 3) (U_l's columns and
        barycentric weights) and down_cols_l (V_{l+1},) (D_l's columns). No Laplacians: they follow
        from the faces."""
        out = {
            "format": np.array(_FORMAT),
            "key": np.array(self.key),
            "settings": np.array(json.dumps(self.settings, sort_keys=True)),
            "num_levels": np.array(self.num_levels),
        }
        for l in range(self.num_levels):
            out[f"vertices_{l}"] = self.vertices[l].detach().cpu().to(torch.float64).numpy()
            out[f"faces_{l}"] = self.faces[l].cpu().numpy()
        for l in range(self.num_levels - 1):
            out[f"up_cols_{l}"] = self.upsample[l].col_indices().cpu().numpy().reshape(-1, 3)
            out[f"up_weights_{l}"] = self.upsample[l].values().cpu().to(torch.float64).numpy().reshape(-1, 3)
            out[f"down_cols_{l}"] = self.downsample[l].col_indices().cpu().numpy()
        return out

    def save(self, path) -> None:
        """Saves to an .npz file, atomically (temporary file in the same folder + os.replace)."""
        buf = io.BytesIO()
        np.savez(buf, **self.to_arrays())
        atomic_write_bytes(path, buf.getvalue())

    @classmethod
    def load(cls, path) -> "MeshHierarchy":
        """Loads a file written by :meth:`save`; ValueError naming the file when it is not a valid one.
        The Laplacians are recomputed from the faces."""
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: file not found") from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise ValueError(f"{path}: not a readable mesh hierarchy file ({type(e).__name__}: {e})") from None
        try:
            return cls.from_arrays(data)
        except (KeyError, ValueError, TypeError, IndexError, RuntimeError) as e:
            raise ValueError(f"{path}: invalid mesh hierarchy file ({type(e).__name__}: {e})") from None

    @classmethod
    def from_arrays(cls, data: dict[str, np.ndarray]) -> "MeshHierarchy":
        """The hierarchy of :meth:`to_arrays`' arrays, validated, with the Laplacians recomputed.

        Raises:
            KeyError: a missing array. ValueError: another format, or arrays that do not fit
                together (shapes, face indices, up-sampling weights that are not convex combinations).
        """
        if int(data["format"]) != _FORMAT:
            raise ValueError(f"format {int(data['format'])}, expected {_FORMAT}")
        n = int(data["num_levels"])
        if n < 1:
            raise ValueError(f"num_levels {n}")
        verts, faces = [], []
        for l in range(n):
            v, f = _as_mesh(data[f"vertices_{l}"], data[f"faces_{l}"], f"level {l}")
            verts.append(v)
            faces.append(f)
        ups, downs = [], []
        for l in range(n - 1):
            nf, nc = len(verts[l]), len(verts[l + 1])
            cols, w, down = data[f"up_cols_{l}"], data[f"up_weights_{l}"], data[f"down_cols_{l}"]
            if cols.shape != (nf, 3) or w.shape != (nf, 3) or down.shape != (nc,):
                raise ValueError(
                    f"level {l}: operator shapes {cols.shape}, {w.shape}, {down.shape} do not match "
                    f"{nf} and {nc} vertices"
                )
            if not (np.isfinite(w).all() and (w >= 0).all() and np.allclose(w.sum(axis=1), 1.0)):
                raise ValueError(f"level {l}: up-sampling weights are not convex combinations")
            ups.append(_csr(np.arange(0, 3 * nf + 1, 3), cols.reshape(-1), w.reshape(-1), (nf, nc)))
            downs.append(_csr(np.arange(nc + 1), down, np.ones(nc), (nc, nf)))
        return cls._assemble(verts, faces, ups, downs, str(data["key"]), json.loads(str(data["settings"])))

    @classmethod
    def _assemble(cls, verts, faces, ups, downs, key, settings) -> "MeshHierarchy":
        from pymeshpose.graph import scaled_laplacian

        fts = tuple(torch.from_numpy(f) for f in faces)
        return cls(
            vertices=tuple(torch.from_numpy(v) for v in verts),
            faces=fts,
            laplacians=tuple(scaled_laplacian(f, len(v), dtype=torch.float64) for f, v in zip(fts, verts)),
            upsample=tuple(ups),
            downsample=tuple(downs),
            key=key,
            settings=settings,
        )

    def __repr__(self) -> str:
        return f"MeshHierarchy(num_vertices={self.num_vertices}, key={self.key[:12]}..., device={self.device})"


def _upsampling(fine: np.ndarray, coarse_v: np.ndarray, coarse_f: np.ndarray) -> torch.Tensor:
    _, face, bary = closest_points_on_mesh(fine, coarse_v, coarse_f)
    cols = coarse_f[face]
    order = np.argsort(cols, axis=1)  # sorted columns within each CSR row
    cols = np.take_along_axis(cols, order, axis=1)
    bary = np.take_along_axis(bary, order, axis=1)
    n = len(fine)
    return _csr(np.arange(0, 3 * n + 1, 3), cols.reshape(-1), bary.reshape(-1), (n, len(coarse_v)))


def build_mesh_hierarchy(
    vertices,
    faces,
    num_vertices: int = DEFAULT_NUM_VERTICES,
    num_levels: int = 3,
    factor: int = 4,
    cache_dir=None,
    use_cache: bool = True,
) -> MeshHierarchy:
    """Builds (or loads from the disk cache) the mesh hierarchy of an object.

    Level 0 is the mesh decimated to ``num_vertices`` (:func:`decimate`; a mesh with fewer vertices is
    used as it is, cleaned); level l to about ``num_vertices / factor**l``, decimated from level l - 1.
    Default: about 1000, 250 and 63 vertices.

    Cache: ``<cache_dir>/hierarchy/<key>.npz`` with key = SHA-256 of the mesh content (:func:`mesh_hash`),
    the settings and the format version, so a changed mesh or setting builds a new entry; a file that
    cannot be read back is rebuilt (with a warning) and replaced. Writes are atomic.

    Args:
        vertices: (V, 3) float array or tensor, mm, model frame. faces: (F, 3) int.
        num_vertices: vertices of level 0, >= 4.
        num_levels: >= 1.
        factor: vertex ratio between consecutive levels, >= 2.
        cache_dir: cache root; None for :func:`default_cache_dir`.
        use_cache: False builds without reading or writing the cache.

    Returns:
        The :class:`MeshHierarchy` (CPU, float64).
    """
    v, f = _as_mesh(vertices, faces)
    for name, value, low in (
        ("num_vertices", num_vertices, 4),
        ("num_levels", num_levels, 1),
        ("factor", factor, 2),
    ):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
    targets = [int(round(num_vertices / factor**l)) for l in range(num_levels)]
    if targets[-1] < 4:
        raise ValueError(
            f"num_levels: level {num_levels - 1} would have {num_vertices} / {factor}^{num_levels - 1} "
            f"= {targets[-1]} < 4 vertices; use fewer levels or more vertices"
        )
    settings = {"num_vertices": int(num_vertices), "num_levels": int(num_levels), "factor": int(factor)}
    key = hashlib.sha256(f"{_FORMAT}|{json.dumps(settings, sort_keys=True)}|{mesh_hash(v, f)}".encode()).hexdigest()
    path = Path(cache_dir if cache_dir is not None else default_cache_dir()) / "hierarchy" / f"{key}.npz"
    if use_cache and path.is_file():
        try:
            h = MeshHierarchy.load(path)
            if h.key == key:
                return h
            warnings.warn(f"{path}: key mismatch; rebuilding the mesh hierarchy", RuntimeWarning, stacklevel=2)
        except ValueError as e:
            warnings.warn(f"{e}; rebuilding the mesh hierarchy", RuntimeWarning, stacklevel=2)

    verts, fcs = [], []
    cur_v, cur_f = v, f
    for target in targets:
        cur_v, cur_f = decimate(cur_v, cur_f, target)
        verts.append(cur_v)
        fcs.append(cur_f)
    ups = [_upsampling(verts[l], verts[l + 1], fcs[l + 1]) for l in range(num_levels - 1)]
    downs = []
    for l in range(num_levels - 1):
        nc = len(verts[l + 1])
        downs.append(_csr(np.arange(nc + 1), _nearest(verts[l + 1], verts[l]), np.ones(nc), (nc, len(verts[l]))))
    h = MeshHierarchy._assemble(verts, fcs, ups, downs, key, settings)
    if use_cache:
        h.save(path)
    return h
