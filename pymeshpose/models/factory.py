"""The pose network of an object, built from a config: one definition for training and inference.

A config is a :class:`pymeshpose.train.TrainConfig` or its dict (as checkpoints and release files
store it). The network's architecture depends on the fields :data:`NETWORK_FIELDS` (and on ``lambda_r``,
:func:`has_rotation_head`); the ROI crop
it was trained on on ``roi_pad`` (:func:`roi_pad`; configs written before it was recorded were
trained with :data:`pymeshpose.geometry.boxes.ROI_PAD`).
"""

from __future__ import annotations

from typing import Any, Mapping

from pymeshpose.data.objects import ObjectModel
from pymeshpose.geometry.boxes import ROI_PAD
from pymeshpose.geometry.hierarchy import MeshHierarchy, build_mesh_hierarchy
from pymeshpose.models.posenet import MeshPoseNet

__all__ = [
    "NETWORK_FIELDS",
    "build_hierarchy",
    "build_network",
    "has_rotation_head",
    "network_from_hierarchy",
    "roi_pad",
]

#: The config fields the network and its mesh hierarchy are built from.
NETWORK_FIELDS = ("roi_size", "mesh_vertices", "mesh_levels", "mesh_factor")


def _field(config: Any, name: str) -> Any:
    if isinstance(config, Mapping):
        if name not in config:
            raise KeyError(name)
        return config[name]
    return getattr(config, name)


def roi_pad(config: Any) -> float:
    """The ROI padding factor the network was trained with (``ROI_PAD`` where the config has none)."""
    try:
        return float(_field(config, "roi_pad"))
    except (KeyError, AttributeError):
        return ROI_PAD


def build_hierarchy(model: ObjectModel, config: Any) -> MeshHierarchy:
    """The object's mesh hierarchy of ``config`` (mesh_vertices, mesh_levels, mesh_factor)."""
    return build_mesh_hierarchy(
        model.vertices,
        model.faces,
        int(_field(config, "mesh_vertices")),
        int(_field(config, "mesh_levels")),
        int(_field(config, "mesh_factor")),
    )


def network_from_hierarchy(hierarchy: MeshHierarchy, diameter: float, config: Any) -> MeshPoseNet:
    """The :class:`MeshPoseNet` of ``config`` on a given mesh hierarchy (an object of ``diameter`` mm),
    weights from the current torch random state."""
    return MeshPoseNet.from_hierarchy(
        hierarchy, float(diameter), roi_size=int(_field(config, "roi_size")), rotation_head=has_rotation_head(config)
    )


def has_rotation_head(config: Any) -> bool:
    """Whether the network of ``config`` has the auxiliary rotation head (``lambda_r`` > 0; configs
    written before the field existed have none)."""
    try:
        return float(_field(config, "lambda_r")) > 0
    except (KeyError, AttributeError):
        return False


def build_network(
    model: ObjectModel, config: Any, hierarchy: MeshHierarchy | None = None
) -> tuple[MeshPoseNet, MeshHierarchy]:
    """The object's :class:`MeshPoseNet` as training builds it (weights from the current torch random
    state), and its mesh hierarchy (built from ``config`` unless given)."""
    if hierarchy is None:
        hierarchy = build_hierarchy(model, config)
    return network_from_hierarchy(hierarchy, model.diameter, config), hierarchy
