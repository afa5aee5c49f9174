"""The estimate of one object's pose, and what it was computed from (:class:`Pose`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pymeshpose.data.crops import roi_matrix
from pymeshpose.geometry.lifting import drop_speckle

__all__ = ["SCORE_ALPHA", "Pose", "clean_masks"]

#: Residual scale of the score, as a fraction of the object's diameter (module docstring).
SCORE_ALPHA = 0.05
#: The timed stages of :meth:`PoseEstimator.estimate` (``last_timings``), in order.
_STAGES = ("crop", "network", "centroid", "lift", "output")


@dataclass(frozen=True, eq=False)
class Pose:
    """One object's estimated pose and what it was computed from.

    Attributes:
        obj_id: the object.
        R: (3, 3) float64 rotation, model -> camera. t: (3,) float64, mm, camera frame;
            x_cam = R @ x_model + t.
        score: in (0, 1], the pose's confidence (:class:`pymeshpose.PoseEstimator`'s ``score``,
            module docstring): by default ``silhouette_iou``; the paper's is the reconstruction
            score times the detection score.
        box: (4,) float64 (x0, y0, x1, y1), the detection box, image pixels.
        roi: (4,) float64 (x0, y0, x1, y1), the square ROI cropped around it, image pixels.
        centroid: (2,) float64 (u, v), the projected object centre, image pixels (sub-pixel).
        mask: (S, S) float32 mask probabilities in the ROI (row i, column j: ROI pixel (j, i)).
        heatmap: (S, S) float32 centroid heatmap in the ROI.
        mesh: (V, 3) float32, mm, the reconstructed mesh in the allocentric frame (the model
            rotated by about R_a, its origin at 0); :meth:`mesh_camera` places it in the camera frame.
        R_allo: (3, 3) float64, the allocentric rotation R_a; R = R_c R_a.
        residual: mm, the reconstruction residual after Procrustes alignment.
        reconstruction_score: exp(-residual / (alpha * diameter)) in (0, 1].
        detection_score: the detection's score (1.0 when it had none).
        roi_image: (S, S, 3) uint8 RGB, the crop the network saw.
        silhouette_iou: in [0, 1], the intersection over union, in the ROI, of the predicted mask
            (``mask > mask_threshold``) and the silhouette of the object's mesh rendered in the
            pose (R, t); None where it was not computed.
    """

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    score: float
    box: np.ndarray
    roi: np.ndarray
    centroid: np.ndarray
    mask: np.ndarray
    heatmap: np.ndarray
    mesh: np.ndarray
    R_allo: np.ndarray
    residual: float
    reconstruction_score: float
    detection_score: float
    roi_image: np.ndarray = field(repr=False)
    silhouette_iou: float | None = None

    def mesh_camera(self) -> np.ndarray:
        """(V, 3) float64, mm: the reconstructed mesh in the camera frame, ``x = R_c x_allo + t``."""
        R_c = self.R @ self.R_allo.T
        return self.mesh.astype(np.float64) @ R_c.T + self.t

    def image_mask(self, height: int, width: int, threshold: float = 0.5) -> np.ndarray:
        """(height, width) bool, the ROI mask (``mask > threshold``) resampled into the image."""
        import cv2

        A = roi_matrix(self.roi, self.mask.shape[0])
        warped = cv2.warpAffine(
            self.mask,
            np.linalg.inv(A)[:2],
            (int(width), int(height)),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        return warped > threshold

    def to_dict(self) -> dict:
        """JSON-ready summary: obj_id, R (9, row-major), t (mm), score, box, centroid, residual and
        the scores it was made of."""
        return {
            "obj_id": int(self.obj_id),
            "R": [float(x) for x in self.R.reshape(-1)],
            "t": [float(x) for x in self.t],
            "score": float(self.score),
            "box": [float(x) for x in self.box],
            "centroid": [float(x) for x in self.centroid],
            "residual_mm": float(self.residual),
            "reconstruction_score": float(self.reconstruction_score),
            "detection_score": float(self.detection_score),
            "silhouette_iou": None if self.silhouette_iou is None else float(self.silhouette_iou),
        }


#: Drops speckle from predicted masks: :func:`pymeshpose.geometry.lifting.drop_speckle` (predict
#: measures the mask box the same way inside the C++ lifting kernel, ``min_fraction=MASK_MIN_FRACTION``).
clean_masks = drop_speckle
