"""The networks and their losses: detector, fine localizer, GraphCNN, the full pose network.

Data flow: image -> :class:`CenterNetDetector` (boxes) -> ROI crop -> :class:`MeshPoseNet`
(:class:`Localizer`: mask and centroid heatmap; :class:`GraphCNN`: allocentric mesh; Procrustes: R_a).
"""

from pymeshpose.models.detector import CenterNetDetector, Detections, decode_detections, detector_loss, detector_targets
from pymeshpose.models.graphcnn import GraphCNN, MeshDecoder, MeshEncoder
from pymeshpose.models.localizer import Localizer, decode_centroid, gaussian_heatmap, localizer_targets
from pymeshpose.models.losses import (
    MeshPoseLoss,
    closest_symmetry,
    edge_loss,
    heatmap_loss,
    laplacian_loss,
    localizer_loss,
    mask_loss,
    rotation_loss,
    symmetric_ground_truth,
    vertex_loss,
)
from pymeshpose.models.posenet import MeshPoseNet, align_to_canonical

__all__ = [
    "CenterNetDetector",
    "Detections",
    "GraphCNN",
    "Localizer",
    "MeshDecoder",
    "MeshEncoder",
    "MeshPoseLoss",
    "MeshPoseNet",
    "align_to_canonical",
    "closest_symmetry",
    "decode_centroid",
    "decode_detections",
    "detector_loss",
    "detector_targets",
    "edge_loss",
    "gaussian_heatmap",
    "heatmap_loss",
    "laplacian_loss",
    "localizer_loss",
    "localizer_targets",
    "mask_loss",
    "rotation_loss",
    "symmetric_ground_truth",
    "vertex_loss",
]
