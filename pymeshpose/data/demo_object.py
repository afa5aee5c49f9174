"""The demo object: a small, asymmetric, colourful mesh made in code (no data licence involved).

``pymeshpose demo`` trains on it when no dataset is given. The surface is star-shaped about the
model-frame origin (so it is a closed, manifold, genus-0 mesh): a subdivided icosphere whose vertex
in unit direction n is moved to

    x(n) = r(n) n,   r(n) = e(n) (1 + sum_k a_k exp(-|n - c_k|^2 / (2 s_k^2))),

with e(n) the radius of an ellipsoid of semi-axes (55, 39, 28) mm and four bumps (a_k, c_k, s_k)
placed so that no rotation but the identity maps the shape onto itself. Its vertex colours (a hue
that turns with the azimuth, darker bands of latitude and three saturated spots) differ on every
side, so the pose is visible from any viewpoint. About 2560 vertices, 5120 faces, diameter ~140 mm,
no symmetries.

:func:`write_demo_dataset` writes it as a one-object BOP dataset (camera.json, models/ with
models_info.json and obj_000001.ply), which is what :func:`pymeshpose.data.synth.synthesize` needs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pymeshpose.data.bop import save_camera, save_models_info
from pymeshpose.data.objects import ObjectModel

__all__ = ["DEMO_CAMERA", "DEMO_DATASET", "DEMO_OBJ_ID", "make_demo_object", "write_demo_dataset"]

DEMO_DATASET = "demo"
DEMO_OBJ_ID = 1
#: A 320 x 240 camera (LM-O's field of view at half resolution): small images keep the demo fast.
DEMO_CAMERA = {
    "K": np.array([[286.2, 0.0, 159.5], [0.0, 286.8, 119.5], [0.0, 0.0, 1.0]]),
    "width": 320,
    "height": 240,
    "depth_scale": 1.0,
}

_SEMI_AXES = np.array([55.0, 39.0, 28.0])
# (amplitude, unit centre direction (unnormalised here), width) of each bump
_BUMPS = (
    (0.80, (0.8, 0.5, 0.3), 0.30),    # a horn towards +x +y
    (0.35, (-0.3, -0.9, 0.4), 0.30),  # a knob towards -y
    (0.70, (-0.2, 0.1, 1.0), 0.22),   # a fin on top
    (0.25, (-0.9, 0.3, -0.3), 0.45),  # a wide bulge at the back
)
_SPOTS = (  # (centre direction, RGB), saturated spots on the surface
    ((0.8, 0.5, 0.3), (230, 30, 30)),
    ((-0.3, -0.9, 0.4), (30, 60, 230)),
    ((0.2, -0.4, -0.9), (250, 220, 20)),
)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """HSV in [0, 1] to RGB in [0, 1] (the standard hexcone model), arrays of one shape -> (..., 3)."""
    i = np.floor(h * 6.0) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    table = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)]
    out = np.zeros(h.shape + (3,))
    for k, (r, g, b) in enumerate(table):
        sel = i == k
        out[sel] = np.stack([r[sel], g[sel], b[sel]], axis=-1)
    return out


def make_demo_object(subdivisions: int = 4, obj_id: int = DEMO_OBJ_ID) -> ObjectModel:
    """Builds the demo object (module docstring).

    Args:
        subdivisions: icosphere subdivisions (4: 2562 vertices, 5120 faces; each level x4 faces), >= 1.
        obj_id: the id to attach.

    Returns:
        The :class:`~pymeshpose.data.objects.ObjectModel`, mm, model frame centred near its centroid,
        with vertex colours and no symmetries.
    """
    import trimesh

    if not isinstance(subdivisions, int) or isinstance(subdivisions, bool) or not 1 <= subdivisions <= 6:
        raise ValueError(f"subdivisions: expected an integer in [1, 6], got {subdivisions!r}")
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    n = _unit(sphere.vertices)
    ellipsoid = 1.0 / np.sqrt(((n / _SEMI_AXES) ** 2).sum(axis=1))
    bumps = np.zeros(len(n))
    for amplitude, centre, width in _BUMPS:
        d2 = ((n - _unit(centre)) ** 2).sum(axis=1)
        bumps += amplitude * np.exp(-d2 / (2 * width**2))
    vertices = n * (ellipsoid * (1.0 + bumps))[:, None]
    vertices -= vertices.mean(axis=0)

    azimuth = np.arctan2(n[:, 1], n[:, 0])
    elevation = np.arcsin(np.clip(n[:, 2], -1.0, 1.0))
    hue = (azimuth / (2 * np.pi)) % 1.0
    value = 0.55 + 0.4 * (0.5 + 0.5 * np.cos(6.0 * elevation))
    saturation = np.full(len(n), 0.55)
    rgb = _hsv_to_rgb(hue, saturation, value)
    for centre, color in _SPOTS:
        w = np.exp(-((n - _unit(centre)) ** 2).sum(axis=1) / (2 * 0.12**2))[:, None]
        rgb = (1 - w) * rgb + w * (np.array(color) / 255.0)
    colors = np.round(255 * np.clip(rgb, 0, 1)).astype(np.uint8)
    return ObjectModel(vertices, np.asarray(sphere.faces, dtype=np.int64), colors=colors, obj_id=obj_id,
                       source="pymeshpose demo object")


def write_demo_dataset(root, dataset: str = DEMO_DATASET, obj: ObjectModel | None = None) -> Path:
    """Writes the demo object as a BOP dataset ``<root>/<dataset>`` (camera.json and models/).

    Args:
        root: the BOP root folder (created if missing).
        dataset: the dataset's folder name.
        obj: the object (default :func:`make_demo_object`); its ``obj_id`` names the PLY file.

    Returns:
        The dataset folder.
    """
    obj = make_demo_object() if obj is None else obj
    obj_id = DEMO_OBJ_ID if obj.obj_id is None else obj.obj_id
    folder = Path(root) / dataset
    models = folder / "models"
    models.mkdir(parents=True, exist_ok=True)
    save_camera(folder / "camera.json", DEMO_CAMERA)
    obj.to_trimesh().export(models / f"obj_{obj_id:06d}.ply", encoding="binary", vertex_normal=True)
    save_models_info(models / "models_info.json", {obj_id: obj.model_info()})
    return folder
