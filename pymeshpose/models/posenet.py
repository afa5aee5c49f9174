"""The pose network: fine localizer + mesh reconstruction + Procrustes, trained end to end.

Frames and the allocentric convention (used by training and inference alike). A pose (R, t) maps
the model frame to the camera frame, x_cam = R x_model + t (BOP). The centroid ray's rotation R_c
(:func:`pymeshpose.geometry.ray_rotation`) turns the camera's principal axis (0, 0, 1) onto the ray
through the projected object centre. The allocentric rotation is the egocentric one with R_c
removed:

    R_a = R_c^T R,        R = R_c R_a,        t = R_c (0, 0, d)^T

so R_a is what the object's orientation looks like from a virtual camera looking straight at it,
which is what the ROI shows. The network reconstructs the mesh in that frame, V^ = V_can R_a^T
(model origin at 0), and Procrustes recovers R_a from it; the ground truth R_a of a training sample
is R_c^T R_gt with R_c from the ground-truth centroid projection.
"""

from __future__ import annotations

import torch
from torch import nn

from pymeshpose._checks import check_tensor
from pymeshpose.models.graphcnn import GraphCNN
from pymeshpose.models.localizer import Localizer, decode_centroid
from pymeshpose.ops import procrustes


def align_to_canonical(canonical: torch.Tensor, mesh: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation of a reconstructed mesh relative to the canonical one, and the fit's residual.

    R_a = procrustes(V_can, V^) minimises sum_i ||R (V_can,i - c) - (V^_i - c^)||^2 with c, c^ the
    centroids; residual = 1/V sum_i ||R_a (V_can,i - c) - (V^_i - c^)||.

    Args:
        canonical: (V, 3) float, V_can, model frame, mm.
        mesh: (B, V, 3) float, the reconstructed vertices V^, allocentric frame, mm, same dtype.

    Returns:
        ``(R_a, residual)``: (B, 3, 3) rotations and (B,) mm; both differentiable.
    """
    check_tensor(canonical, "canonical", shape=("V", 3))
    check_tensor(mesh, "mesh", shape=("B", canonical.shape[0], 3))
    can = canonical.unsqueeze(0).expand(mesh.shape[0], -1, -1)
    R_a = procrustes(can, mesh)
    aligned = (can - can.mean(1, keepdim=True)) @ R_a.mT
    residual = (aligned - (mesh - mesh.mean(1, keepdim=True))).norm(dim=-1).mean(-1)
    return R_a, residual


def _blend(predicted: torch.Tensor, gt: torch.Tensor | None, teacher: float) -> torch.Tensor:
    if gt is None:
        return predicted
    if teacher == 1.0:
        return gt
    return teacher * gt.to(predicted.dtype) + (1.0 - teacher) * predicted


class MeshPoseNet(nn.Module):
    """Localizer -> GraphCNN -> Procrustes, for one object.

    The GraphCNN sees the ROI image with the localizer's predicted mask probability
    (sigmoid of the scale-0 logits) and scale-0 heatmap, so the mesh and rotation losses also train
    the localizer (end to end, as the paper); :meth:`forward` accepts ground-truth mask and heatmap
    instead (teacher forcing, for ablations).

    Args:
        localizer: the fine localizer (its ``in_size`` is the ROI side S).
        graphcnn: the mesh-reconstruction stage, same S.
        canonical: (V_0, 3) float, the canonical output mesh V_can (level 0 of the hierarchy), model
            frame, mm.
    """

    def __init__(self, localizer: Localizer, graphcnn: GraphCNN, canonical: torch.Tensor):
        super().__init__()
        if localizer.in_size != graphcnn.encoder.in_size:
            raise ValueError(
                f"graphcnn: expected the localizer's ROI size {localizer.in_size}, got {graphcnn.encoder.in_size}"
            )
        check_tensor(canonical, "canonical", shape=(graphcnn.num_vertices, 3), finite=True)
        self.localizer = localizer
        self.graphcnn = graphcnn
        self.register_buffer("canonical", canonical.detach().to(torch.float32).clone())

    @classmethod
    def from_hierarchy(
        cls,
        hierarchy,
        diameter: float,
        roi_size: int = 128,
        localizer_widths: tuple[int, int, int, int, int] = (8, 16, 32, 64, 96),
        encoder_widths: tuple[int, ...] = (16, 32, 64, 128, 256),
        latent: int = 256,
        hidden: tuple[int, ...] | None = None,
        K: int = 3,
        rotation_head: bool = False,
    ) -> MeshPoseNet:
        """Builds the network for an object from its mesh hierarchy.

        Args:
            hierarchy: the object's :class:`pymeshpose.geometry.hierarchy.MeshHierarchy`; level 0 is
                the output mesh and its vertices the canonical mesh.
            diameter: the object's diameter, mm.
            roi_size: ROI side S.
            localizer_widths: see :class:`Localizer`.
            encoder_widths, latent, hidden, K: see :class:`GraphCNN`; ``hidden`` None gives 64
                channels on every level but the finest, 32 there.
            rotation_head: see :class:`GraphCNN`.
        """
        levels = hierarchy.num_levels
        if hidden is None:
            hidden = (64,) * (levels - 1) + (32,)
        localizer = Localizer(roi_size, localizer_widths)
        graphcnn = GraphCNN(
            hierarchy.laplacians,
            hierarchy.upsample,
            diameter,
            roi_size,
            encoder_widths,
            latent,
            hidden,
            K,
            rotation_head,
        )
        return cls(localizer, graphcnn, hierarchy.vertices[0])

    @property
    def roi_size(self) -> int:
        return self.localizer.in_size

    def forward(
        self,
        roi_images: torch.Tensor,
        gt_mask: torch.Tensor | None = None,
        gt_heatmap: torch.Tensor | None = None,
        teacher: float = 1.0,
    ) -> dict:
        """Runs the three stages.

        Args:
            roi_images: (B, 3, S, S) float RGB in [0, 1], the ROI crops.
            gt_mask: optional (B, 1, S, S) float in [0, 1]: fed to the GraphCNN instead of the
                predicted mask (teacher forcing); the localizer still runs and is still supervised.
            gt_heatmap: optional (B, 1, S, S) float, likewise for the heatmap.
            teacher: in [0, 1], the share of the given ground truth in what the GraphCNN sees:
                ``teacher * gt + (1 - teacher) * predicted`` (1: the ground truth alone; a value
                between lets a training schedule hand over from the ground truth to the localizer,
                whose outputs then still get gradient from the mesh and rotation losses).

        Returns:
            dict with
            "masks": list of 3 (B, 1, S / 2^i, S / 2^i) mask logits, scale 0 (full) first;
            "heatmaps": list of 3 centroid heatmaps, same shapes;
            "mesh": (B, V_0, 3) mm, the reconstructed mesh, allocentric frame;
            "R_a": (B, 3, 3), procrustes(V_can, mesh): R_a (V_can - c) ~ mesh - c';
            "residual": (B,) mm, mean over vertices of ||R_a (V_can,i - c) - (mesh_i - c')||, the
            reconstruction's distance to a rigid copy of the canonical mesh (a self-check);
            "R_head": (B, 3, 3), in training mode where the GraphCNN has a rotation head, its
            auxiliary allocentric rotation.
        """
        loc = self.localizer(roi_images)
        if not 0.0 <= teacher <= 1.0:
            raise ValueError(f"teacher: expected a share in [0, 1], got {teacher!r}")
        mask = _blend(torch.sigmoid(loc["masks"][0]), gt_mask, teacher)
        heatmap = _blend(loc["heatmaps"][0], gt_heatmap, teacher)
        z = self.graphcnn.encode(roi_images, mask.to(roi_images.dtype), heatmap.to(roi_images.dtype))
        mesh = self.graphcnn.decode(z)
        R_a, residual = align_to_canonical(self.canonical.to(mesh.dtype), mesh)
        out = {"masks": loc["masks"], "heatmaps": loc["heatmaps"], "mesh": mesh, "R_a": R_a, "residual": residual}
        if self.graphcnn.rotation_head is not None and self.training:  # a training signal only
            out["R_head"] = self.graphcnn.head_rotation(z)
        return out

    @torch.no_grad()
    def predict(self, roi_images: torch.Tensor) -> dict:
        """Inference: :meth:`forward` plus the decoded centroid and the scale-0 mask probability.

        Returns:
            :meth:`forward`'s dict plus "mask" (B, 1, S, S) probabilities, "centroid" (B, 2) (u, v)
            ROI pixels (sub-pixel, :func:`decode_centroid`; pixel centres at integers) and
            "centroid_score" (B,) the heatmap peak.
        """
        out = self.forward(roi_images)
        uv, score = decode_centroid(out["heatmaps"][0])
        out.update(mask=torch.sigmoid(out["masks"][0]), centroid=uv, centroid_score=score)
        return out

    def fuse_batchnorm(self) -> MeshPoseNet:
        """Folds BatchNorm into convolutions in both CNNs, for inference (in place; not trainable after)."""
        self.eval()
        self.localizer.fuse_batchnorm()
        self.graphcnn.fuse_batchnorm()
        return self
