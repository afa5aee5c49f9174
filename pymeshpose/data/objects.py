"""Object models: triangle meshes in millimetres, model frame, with colours, normals and symmetries.

A symmetry is a rigid transform S = [[R_s, t_s], [0, 1]] (t_s in mm) that maps the model onto itself, so
the poses (R, t) and (R R_s, R t_s + t) are indistinguishable: x_cam = R (R_s x + t_s) + t.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from pymeshpose.data.bop import load_models_info, orthonormalize
from pymeshpose.geometry.hierarchy import (
    DEFAULT_NUM_VERTICES,
    MeshHierarchy,
    build_mesh_hierarchy,
    clean_mesh,
    mesh_hash,
)

__all__ = ["ObjectModel", "compute_diameter", "symmetry_transforms", "DEFAULT_MAX_SYM_DISC_STEP"]

#: BOP toolkit's default (eval_calc_errors.py): see :func:`symmetry_transforms`.
DEFAULT_MAX_SYM_DISC_STEP = 0.01

_UNIT_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def _fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (deterministic)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def compute_diameter(points: np.ndarray) -> float:
    """The exact diameter of a point set: the largest distance between two of its points.

    Exact, not a bound. Anchors a (the extreme points along 64 directions, and the bounding-box centre)
    give a lower bound d0 = max |p - a| and, per point, the upper bound
    u_i = min_a (|p_i - a| + max_j |p_j - a|) on its distance to any point; only points with u_i >= d0
    can be an endpoint, and their pairs are compared exhaustively, in blocks (Gram-matrix distances with
    an exact re-check of the pairs within rounding of the maximum). Typical object meshes keep a few
    thousand points; near-spherical point sets keep nearly all (O(N^2)).

    Args:
        points: (N, 3) float, any unit (the result has the same unit).

    Returns:
        The diameter as a float (0.0 for fewer than two distinct points).
    """
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"points: expected shape (N, 3), got {P.shape}")
    if not np.isfinite(P).all():
        raise ValueError("points: expected finite values, got NaN or inf")
    P = np.unique(P, axis=0)
    if len(P) < 2:
        return 0.0
    P = P - 0.5 * (P.min(axis=0) + P.max(axis=0))
    proj = P @ _fibonacci_directions(64).T
    anchors = np.vstack([P[np.unique(np.concatenate([proj.argmin(axis=0), proj.argmax(axis=0)]))], np.zeros((1, 3))])
    D = np.sqrt(((P[None, :, :] - anchors[:, None, :]) ** 2).sum(axis=2))  # (A, N)
    best = float(D.max())
    upper = (D + D.max(axis=1, keepdims=True)).min(axis=0)
    Q = P[upper >= best * (1.0 - 1e-12)]
    sq = np.einsum("ij,ij->i", Q, Q)
    # Gram-matrix squared distances are off by at most a few ulps of max |q|^2: re-check within tol exactly.
    tol = 1e-9 * float(sq.max())
    best_sq = best * best
    block = max(1, 2_000_000 // len(Q))
    for a in range(0, len(Q), block):
        g = sq[a : a + block, None] + sq[None, :] - 2.0 * (Q[a : a + block] @ Q.T)
        m = float(g.max())
        if m >= best_sq - tol:
            ii, jj = np.nonzero(g >= max(best_sq, m) - tol)
            diff = Q[a + ii] - Q[jj]
            best_sq = max(best_sq, float(np.einsum("ij,ij->i", diff, diff).max()))
    return math.sqrt(best_sq)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Right-handed rotation by ``angle`` (rad) about ``axis``: R = cI + s[a]x + (1 - c) a a^T."""
    a = axis / np.linalg.norm(axis)
    c, s = math.cos(angle), math.sin(angle)
    ax = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return c * np.eye(3) + s * ax + (1.0 - c) * np.outer(a, a)


def symmetry_transforms(
    symmetries_discrete: np.ndarray | None = None,
    symmetries_continuous: Sequence[dict] | None = None,
    max_sym_disc_step: float = DEFAULT_MAX_SYM_DISC_STEP,
) -> np.ndarray:
    """The set of symmetry transforms of an object, identity first (BOP toolkit semantics).

    Reproduces ``bop_toolkit_lib.misc.get_symmetry_transformations``:

    * discrete: the identity, then each given transform;
    * continuous, about ``axis`` through the point ``offset``: n = ceil(pi / max_sym_disc_step) rotations
      by angles 2 pi i / n, i = 0..n-1, as R_i = rot(axis, 2 pi i / n), t_i = offset - R_i offset.
      ``max_sym_disc_step`` is the largest arc, as a fraction of the object diameter, that a point at
      distance diameter / 2 from the axis travels between consecutive rotations (arc = angle * diameter / 2
      <= step * diameter, so the angle step is 2 pi / n <= 2 * max_sym_disc_step rad); the default 0.01
      gives n = 315 rotations, 1.14 degrees apart;
    * combined: with continuous symmetries, every discrete D composed with every continuous C:
      R = R_C R_D, t = R_C t_D + t_C (discrete-major order); else the discrete list.

    Unlike BOP, rotation blocks of the discrete transforms are projected onto SO(3) (models_info stores
    them with 6 significant digits), and exact duplicates (several continuous axes all contribute i = 0)
    are dropped.

    Args:
        symmetries_discrete: (Sd, 4, 4) float, row-major transforms, translation in mm; None for none.
        symmetries_continuous: [{"axis": (3,), "offset": (3,) mm}, ...]; None for none.
        max_sym_disc_step: > 0, see above.

    Returns:
        (S, 4, 4) float64 transforms, mm, model frame; [0] is the identity.
    """
    if not (isinstance(max_sym_disc_step, (int, float)) and 0 < max_sym_disc_step <= math.pi):
        raise ValueError(f"max_sym_disc_step: expected a number in (0, pi], got {max_sym_disc_step!r}")
    disc = [np.eye(4)]
    if symmetries_discrete is not None:
        mats = np.asarray(symmetries_discrete, dtype=np.float64).reshape(-1, 4, 4)
        for m in mats:
            m = m.copy()
            m[:3, :3] = orthonormalize(m[:3, :3])
            m[3] = (0.0, 0.0, 0.0, 1.0)
            disc.append(m)
    cont = []
    for sym in symmetries_continuous or ():
        axis = np.asarray(sym["axis"], dtype=np.float64).reshape(3)
        offset = np.asarray(sym["offset"], dtype=np.float64).reshape(3)
        if not np.linalg.norm(axis) > 0:
            raise ValueError(f"symmetries_continuous: expected a non-zero axis, got {axis.tolist()}")
        n = int(math.ceil(math.pi / max_sym_disc_step))
        for i in range(n):
            m = np.eye(4)
            m[:3, :3] = _rotation(axis, 2.0 * math.pi * i / n)
            m[:3, 3] = offset - m[:3, :3] @ offset
            cont.append(m)
    out = [c @ d for d in disc for c in cont] if cont else disc
    seen, unique = set(), []
    for m in out:
        key = m.tobytes()
        if key not in seen:
            seen.add(key)
            unique.append(m)
    return np.stack(unique)


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (unit length; (0, 0, 0) where the weighted sum vanishes)."""
    v = vertices[faces]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])  # |fn| = 2 * area
    n = np.stack(
        [np.bincount(faces.reshape(-1), np.repeat(fn[:, k], 3), minlength=len(vertices)) for k in range(3)], axis=1
    )
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


class ObjectModel:
    """A rigid object's mesh in millimetres, model frame, with what pose estimation needs of it.

    Construction validates the mesh and, with ``repair=True`` (the default), cleans it in this order:
    vertices with identical coordinates are merged (the first one's colour and normal are kept), faces
    with a repeated vertex or an area below 1e-14 of the squared bbox diagonal are dropped, then vertices
    no face uses are dropped; the counts are in ``repairs``. With ``repair=False`` any of these raises
    ValueError. Always raising ValueError (naming ``source`` and the problem): wrong shapes, NaN or inf
    coordinates, face indices out of range, no faces (a point cloud), or no face left after the clean-up.

    Attributes (all arrays read-only):
        obj_id: int or None.
        vertices: (V, 3) float64, mm, model frame.
        faces: (F, 3) int64, corner order as in the source (BOP: counter-clockwise seen from outside).
        colors: (V, 3) uint8 RGB per vertex, or None.
        normals: (V, 3) float64 unit vertex normals (given, or area-weighted from the faces).
        diameter: float mm, largest distance between two vertices (from models_info.json when loaded
            with :meth:`from_bop` and listed there, else :func:`compute_diameter`).
        bbox_min: (3,) float64 mm, min over vertices of (x, y, z); bbox_size: (3,) max - min.
        symmetries_discrete: (Sd, 4, 4) float64 (Sd = 0 if none), as in models_info.json.
        symmetries_continuous: tuple of {"axis": (3,), "offset": (3,) mm}.
        source: where the model came from (file path or "array"), used in messages.
        repairs: {"merged_vertices", "degenerate_faces", "unreferenced_vertices": int}.
    """

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        colors: np.ndarray | None = None,
        normals: np.ndarray | None = None,
        obj_id: int | None = None,
        diameter: float | None = None,
        symmetries_discrete: np.ndarray | None = None,
        symmetries_continuous: Sequence[dict] | None = None,
        source: str | None = None,
        repair: bool = True,
    ):
        src = str(source) if source is not None else "array"
        self.source = src
        self.obj_id = None if obj_id is None else int(obj_id)
        v = np.array(vertices, dtype=np.float64)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"{src}: vertices: expected shape (V, 3), got {v.shape}")
        if f.size == 0:
            raise ValueError(f"{src}: the mesh has no faces (a point cloud?); an object model needs a triangle mesh")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"{src}: faces: expected shape (F, 3) (triangles), got {f.shape}")
        if not np.issubdtype(f.dtype, np.integer):
            raise TypeError(f"{src}: faces: expected an integer dtype, got {f.dtype}")
        f = f.astype(np.int64)
        bad = ~np.isfinite(v).all(axis=1)
        if bad.any():
            raise ValueError(
                f"{src}: {int(bad.sum())} of {len(v)} vertices have NaN or inf coordinates "
                f"(first: vertex {int(np.flatnonzero(bad)[0])})"
            )
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"{src}: faces: expected vertex indices in [0, {len(v)}), got [{f.min()}, {f.max()}]")
        c = None
        if colors is not None:
            c = np.asarray(colors)
            if c.ndim != 2 or c.shape[0] != len(v) or c.shape[1] not in (3, 4):
                raise ValueError(f"{src}: colors: expected shape ({len(v)}, 3), got {c.shape}")
            if c.dtype != np.uint8:
                raise TypeError(f"{src}: colors: expected dtype uint8, got {c.dtype}")
            c = c[:, :3].copy()
        n = None
        if normals is not None:
            n = np.array(normals, dtype=np.float64)
            if n.shape != v.shape:
                raise ValueError(f"{src}: normals: expected shape {v.shape}, got {n.shape}")
            if not np.isfinite(n).all():
                raise ValueError(f"{src}: normals: expected finite values, got NaN or inf")

        v, f, kept, self.repairs = clean_mesh(v, f, repair=repair, source=src)
        c = None if c is None else c[kept]
        n = None if n is None else n[kept]
        if n is None:
            n = _vertex_normals(v, f)
        self.vertices, self.faces, self.colors, self.normals = v, f, c, n
        self.bbox_min = v.min(axis=0)
        self.bbox_size = v.max(axis=0) - self.bbox_min
        self.diameter = float(diameter) if diameter is not None else compute_diameter(v)
        sd = np.zeros((0, 4, 4)) if symmetries_discrete is None else np.array(symmetries_discrete, dtype=np.float64)
        if sd.size and sd.shape[-2:] != (4, 4) and sd.shape[-1] != 16:
            raise ValueError(f"{src}: symmetries_discrete: expected shape (S, 4, 4), got {sd.shape}")
        if not np.isfinite(sd).all():
            raise ValueError(f"{src}: symmetries_discrete: expected finite values, got NaN or inf")
        self.symmetries_discrete = sd.reshape(-1, 4, 4)
        self.symmetries_continuous = tuple(
            {
                "axis": np.array(s["axis"], dtype=np.float64).reshape(3),
                "offset": np.array(s["offset"], dtype=np.float64).reshape(3),
            }
            for s in (symmetries_continuous or ())
        )
        for k, s in enumerate(self.symmetries_continuous):
            if not (np.isfinite(s["axis"]).all() and np.isfinite(s["offset"]).all() and np.linalg.norm(s["axis"]) > 0):
                raise ValueError(
                    f"{src}: symmetries_continuous[{k}]: expected a finite non-zero axis and a finite offset, "
                    f"got axis {s['axis'].tolist()}, offset {s['offset'].tolist()}"
                )
        for a in (
            self.vertices,
            self.faces,
            self.colors,
            self.normals,
            self.bbox_min,
            self.bbox_size,
            self.symmetries_discrete,
            *(x for s in self.symmetries_continuous for x in s.values()),
        ):
            if a is not None:
                a.setflags(write=False)
        self._symmetries = None

    # -- constructors ---------------------------------------------------------------------------

    @classmethod
    def from_bop(cls, models_dir, obj_id: int, repair: bool = True) -> "ObjectModel":
        """Loads ``<models_dir>/obj_{obj_id:06d}.ply`` (mm) with diameter and symmetries from
        ``<models_dir>/models_info.json`` when that file lists the object."""
        models_dir = Path(models_dir)
        info_path = models_dir / "models_info.json"
        info = load_models_info(info_path).get(int(obj_id), {}) if info_path.is_file() else {}
        mesh = _load_trimesh(models_dir / f"obj_{int(obj_id):06d}.ply")
        return cls._from_trimesh(
            mesh,
            obj_id,
            1.0,
            str(models_dir / f"obj_{int(obj_id):06d}.ply"),
            repair,
            diameter=info.get("diameter"),
            symmetries_discrete=info.get("symmetries_discrete"),
            symmetries_continuous=info.get("symmetries_continuous"),
        )

    @classmethod
    def from_file(
        cls,
        path,
        obj_id: int | None = None,
        units: str = "mm",
        repair: bool = True,
        symmetries_discrete: np.ndarray | None = None,
        symmetries_continuous: Sequence[dict] | None = None,
    ) -> "ObjectModel":
        """Loads any mesh trimesh reads (PLY, OBJ, STL, GLB, OFF, ...), scaled to millimetres.

        Colours: per-vertex colours of the file, or the texture sampled at the vertices, else None.
        Normals: the file's vertex normals where it stores them, else computed by trimesh from the faces.

        Args:
            path: the mesh file.
            obj_id: id to attach.
            units: the file's length unit, "mm", "cm" or "m".
            repair: see the class docstring.
            symmetries_discrete, symmetries_continuous: in mm (after scaling), as in models_info.json.
        """
        if units not in _UNIT_TO_MM:
            raise ValueError(f"units: expected one of {sorted(_UNIT_TO_MM)}, got {units!r}")
        mesh = _load_trimesh(Path(path))
        return cls._from_trimesh(
            mesh,
            obj_id,
            _UNIT_TO_MM[units],
            str(path),
            repair,
            symmetries_discrete=symmetries_discrete,
            symmetries_continuous=symmetries_continuous,
        )

    @classmethod
    def _from_trimesh(cls, mesh, obj_id, scale, source, repair, **kwargs) -> "ObjectModel":
        faces = getattr(mesh, "faces", None)
        if faces is None or len(faces) == 0:
            raise ValueError(f"{source}: the mesh has no faces (a point cloud?); an object model needs a triangle mesh")
        colors = None
        visual = getattr(mesh, "visual", None)
        try:
            if visual is not None and visual.kind == "texture":
                visual = visual.to_color()
            if visual is not None and visual.kind == "vertex":
                colors = np.asarray(visual.vertex_colors, dtype=np.uint8)[:, :3]
        except Exception:  # noqa: BLE001 - a texture trimesh cannot sample just means no colours
            colors = None
        with np.errstate(all="ignore"):
            normals = np.asarray(mesh.vertex_normals, dtype=np.float64)
        if normals.shape != mesh.vertices.shape or not np.isfinite(normals).all():
            normals = None
        return cls(
            np.asarray(mesh.vertices, dtype=np.float64) * scale,
            np.asarray(faces),
            colors=colors,
            normals=normals,
            obj_id=obj_id,
            source=source,
            repair=repair,
            **kwargs,
        )

    # -- derived quantities ---------------------------------------------------------------------

    @property
    def num_vertices(self) -> int:
        return len(self.vertices)

    @property
    def num_faces(self) -> int:
        return len(self.faces)

    @property
    def is_symmetric(self) -> bool:
        """Whether the model has a discrete or continuous symmetry besides the identity."""
        return len(self.symmetries_discrete) > 0 or len(self.symmetries_continuous) > 0

    def symmetry_transforms(self, max_sym_disc_step: float = DEFAULT_MAX_SYM_DISC_STEP) -> np.ndarray:
        """(S, 4, 4) float64 symmetry transforms, identity first (see :func:`symmetry_transforms`)."""
        return symmetry_transforms(self.symmetries_discrete, self.symmetries_continuous, max_sym_disc_step)

    @property
    def symmetries(self) -> np.ndarray:
        """(S, 4, 4) float64 symmetry transforms at the default step, identity first; (1, 4, 4) if none."""
        if self._symmetries is None:
            self._symmetries = self.symmetry_transforms()
            self._symmetries.setflags(write=False)
        return self._symmetries

    def model_info(self) -> dict:
        """This model's ``models_info.json`` entry (the format :func:`load_models_info` returns)."""
        info = {"diameter": self.diameter}
        for k, axis in enumerate("xyz"):
            info[f"min_{axis}"] = float(self.bbox_min[k])
        for k, axis in enumerate("xyz"):
            info[f"size_{axis}"] = float(self.bbox_size[k])
        if len(self.symmetries_discrete):
            info["symmetries_discrete"] = self.symmetries_discrete.copy()
        if self.symmetries_continuous:
            info["symmetries_continuous"] = [{k: a.copy() for k, a in s.items()} for s in self.symmetries_continuous]
        return info

    def content_hash(self) -> str:
        """SHA-256 of the vertices and faces (what the mesh hierarchy cache is keyed by)."""
        return mesh_hash(self.vertices, self.faces)

    def mesh_hierarchy(
        self,
        num_vertices: int = DEFAULT_NUM_VERTICES,
        num_levels: int = 3,
        factor: int = 4,
        cache_dir=None,
        use_cache: bool = True,
    ) -> MeshHierarchy:
        """The GraphCNN's mesh hierarchy of this model (:func:`pymeshpose.geometry.hierarchy.build_mesh_hierarchy`,
        cached on disk)."""
        return build_mesh_hierarchy(
            self.vertices,
            self.faces,
            num_vertices=num_vertices,
            num_levels=num_levels,
            factor=factor,
            cache_dir=cache_dir,
            use_cache=use_cache,
        )

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` of this model (a copy), with vertex colours and normals."""
        import trimesh

        colors = (
            None
            if self.colors is None
            else np.concatenate([self.colors, np.full((len(self.colors), 1), 255, np.uint8)], axis=1)
        )
        return trimesh.Trimesh(
            self.vertices.copy(),
            self.faces.copy(),
            vertex_normals=self.normals.copy(),
            vertex_colors=colors,
            process=False,
        )

    def __repr__(self) -> str:
        return (
            f"ObjectModel(obj_id={self.obj_id}, {self.num_vertices} vertices, {self.num_faces} faces, "
            f"diameter={self.diameter:.3f} mm, {len(self.symmetries)} symmetries, source={self.source!r})"
        )


def _load_trimesh(path: Path):
    import trimesh

    if not path.is_file():
        raise FileNotFoundError(f"{path}: file not found")
    try:
        # not force="mesh": that rebuilds the mesh and drops the normals stored in the file
        mesh = trimesh.load(str(path), process=False)
        if isinstance(mesh, trimesh.Scene):
            mesh = mesh.to_mesh()  # the scene's geometries with their transforms applied, concatenated
    except Exception as e:  # noqa: BLE001 - any parser failure becomes one clear message
        raise ValueError(f"{path}: cannot read the mesh ({type(e).__name__}: {e})") from None
    return mesh
