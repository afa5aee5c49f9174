"""Distractors: random 3D shapes rendered among the targets, never annotated.

Real scenes hold objects the network must not fire on: LINEMOD-OCCLUSION's table carries the
other LINEMOD objects (a vise, a phone, a lamp, ...), whose models a training set of the eight
targets does not have. Domain randomisation (Tremblay et al. 2018, "Training deep networks with
synthetic data"; BOP's PBR renders) puts random "flying distractors" into the scene for that: the
network sees clutter that looks like objects, with real depth order and occlusion, and learns that
only the targets are targets.

:func:`distractor_mesh` makes one: a box, cylinder, cone, capsule, ellipsoid or torus with random
proportions, scaled to a given bounding-sphere diameter, subdivided so that its per-vertex colours
can carry a texture, coloured with one random colour or with a texture image laid over it by a
random planar projection. :class:`Distractors` holds how many a synthetic image gets, how large,
and where (by a target, or anywhere); :class:`pymeshpose.data.synth.RenderedScenes` places and
renders them with the targets, so they occlude and are occluded exactly, and leaves them out of the
annotations (their pixels are background for every instance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from pymeshpose._checks import check_pair as _pair

#: The shapes :func:`distractor_mesh` draws from (uniformly).
KINDS = ("box", "cylinder", "cone", "capsule", "ellipsoid", "torus")

# Shapes with flat faces are shaded flat (face normals); the others smoothly.
_FLAT = {"box"}


@dataclass(frozen=True)
class Distractors:
    """How many random shapes (:func:`distractor_mesh`) a rendered image gets, and where.

    Per image, ``count`` (uniform integer in the range) shapes, each of bounding-sphere diameter
    uniform in ``diameter`` (mm). With probability ``near`` a shape goes by a target (uniformly
    chosen): at ``f * d_target`` from the camera (``f`` uniform in ``distance``, so in front of or
    behind it) with its centre at ``uv_target + o (r_t + r_o) (cos phi, sin phi)`` (``o`` uniform in
    ``offset``; r_t, r_o the projected radii, as :class:`pymeshpose.data.synth.Occlusion` places
    occluders); otherwise anywhere in the image, at a distance of the targets' pose ranges. The
    rotation is uniform. Distractors are never annotated.

    Attributes:
        count: (min, max) shapes per image; (0, 0), the default, adds none.
        diameter: (min, max) bounding-sphere diameter in mm, > 0.
        near: probability in [0, 1] that a shape is placed by a target.
        distance: (min, max) of f for shapes by a target, > 0.
        offset: (min, max) of o for shapes by a target, >= 0.
    """

    count: tuple[int, int] = (0, 0)
    diameter: tuple[float, float] = (40.0, 250.0)
    near: float = 0.6
    distance: tuple[float, float] = (0.7, 1.3)
    offset: tuple[float, float] = (0.3, 1.1)

    def __post_init__(self):
        lo, hi = _pair(self.count, "count", 0)
        if lo != int(lo) or hi != int(hi):
            raise ValueError(f"count: expected a (min, max) pair of integers, got {self.count!r}")
        object.__setattr__(self, "count", (int(lo), int(hi)))
        object.__setattr__(self, "diameter", _pair(self.diameter, "diameter", 1e-6))
        object.__setattr__(self, "distance", _pair(self.distance, "distance", 1e-6))
        object.__setattr__(self, "offset", _pair(self.offset, "offset", 0.0))
        if not (0.0 <= float(self.near) <= 1.0):
            raise ValueError(f"near: expected a probability in [0, 1], got {self.near!r}")
        object.__setattr__(self, "near", float(self.near))

    @property
    def enabled(self) -> bool:
        """Whether an image can get any distractor (``count``'s max > 0)."""
        return self.count[1] > 0


@dataclass(frozen=True, eq=False)
class DistractorMesh:
    """A distractor's mesh, in the layout the renderer and the synthesiser take.

    Attributes:
        obj_id: 0 (no BOP object has it).
        vertices: (V, 3) float32, mm, centred on the bounding sphere's centre (about the origin).
        faces: (F, 3) int64.
        colors: (V, 3) uint8 RGB.
        normals: (V, 3) float32 unit vertex normals (smooth shading), or None (flat shading).
        kind: which of :data:`KINDS`.
    """

    obj_id: int
    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    normals: np.ndarray | None
    kind: str


def _base_shape(rng: np.random.Generator, kind: str) -> trimesh.Trimesh:
    """The unscaled shape (sizes about 1), random proportions."""
    a, b = rng.uniform(0.25, 1.0, 2)
    if kind == "box":
        return trimesh.creation.box(extents=(1.0, a, b))
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=0.5 * a, height=1.0, sections=24)
    if kind == "cone":
        return trimesh.creation.cone(radius=0.5 * a, height=1.0, sections=24)
    if kind == "capsule":
        return trimesh.creation.capsule(height=1.0, radius=0.5 * a, count=(12, 12))
    if kind == "ellipsoid":
        m = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
        m.apply_scale((1.0, max(a, 0.3), max(b, 0.3)))
        return m
    if kind == "torus":
        return trimesh.creation.torus(
            major_radius=0.5, minor_radius=0.5 * max(0.2, 0.6 * a), major_sections=32, minor_sections=16
        )
    raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")


def _planar_colors(rng: np.random.Generator, vertices: np.ndarray, texture: np.ndarray) -> np.ndarray:
    """Samples ``texture`` at the vertices projected on a random plane, stretched over the mesh."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    uv = vertices @ q[:, :2]
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    uv = (uv - lo) / np.maximum(hi - lo, 1e-9)
    h, w = texture.shape[:2]
    cols = np.clip(np.round(uv[:, 0] * (w - 1)), 0, w - 1).astype(np.int64)
    rows = np.clip(np.round(uv[:, 1] * (h - 1)), 0, h - 1).astype(np.int64)
    return np.ascontiguousarray(texture[rows, cols], dtype=np.uint8)


def distractor_mesh(
    rng: np.random.Generator,
    diameter: float,
    texture: np.ndarray | None = None,
    kind: str | None = None,
    max_edges: int = 16,
) -> DistractorMesh:
    """One random distractor shape (module docstring).

    Args:
        rng: the random generator (every draw comes from it).
        diameter: mm, the diameter of the returned mesh's bounding sphere about the origin, > 0.
        texture: (h, w, 3) uint8 RGB laid over the shape by a random planar projection; None: one
            random colour, with +-12 levels of per-vertex noise.
        kind: one of :data:`KINDS`; None: uniform among them.
        max_edges: the shape is subdivided until no edge is longer than ``diameter / max_edges``
            (so a texture shows), >= 1.

    Returns:
        A :class:`DistractorMesh`.
    """
    if not (np.isfinite(diameter) and diameter > 0):
        raise ValueError(f"diameter: expected a finite number > 0 (mm), got {diameter!r}")
    if int(max_edges) < 1:
        raise ValueError(f"max_edges: expected an integer >= 1, got {max_edges!r}")
    if texture is not None:
        texture = np.asarray(texture)
        if texture.ndim != 3 or texture.shape[2] != 3 or texture.dtype != np.uint8 or 0 in texture.shape[:2]:
            raise ValueError(f"texture: expected an (h, w, 3) uint8 image, got {texture.dtype} {texture.shape}")
    kind = KINDS[int(rng.integers(len(KINDS)))] if kind is None else kind
    mesh = _base_shape(rng, kind)
    mesh.apply_translation(-mesh.bounding_box.centroid)
    mesh.apply_scale(0.5 * float(diameter) / float(np.linalg.norm(mesh.vertices, axis=1).max()))
    vertices, faces = trimesh.remesh.subdivide_to_size(
        mesh.vertices, mesh.faces, max_edge=float(diameter) / int(max_edges), max_iter=6
    )
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
    if texture is None:
        base = rng.integers(0, 256, 3)
        noise = rng.integers(-12, 13, size=(len(v), 3))
        colors = np.clip(base + noise, 0, 255).astype(np.uint8)
    else:
        colors = _planar_colors(rng, mesh.vertices, texture)
    normals = None if kind in _FLAT else np.ascontiguousarray(mesh.vertex_normals, dtype=np.float32)
    return DistractorMesh(0, v, np.ascontiguousarray(mesh.faces, dtype=np.int64), colors, normals, kind)
