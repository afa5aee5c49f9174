"""6D poses in an image: detection -> ROI -> mask / centroid -> mesh -> rotation -> pose.

:class:`PoseEstimator` runs trained pose networks (one :class:`pymeshpose.models.posenet.MeshPoseNet`
per object, as in the paper) on an RGB image and returns one :class:`Pose` per detection.

Conventions: a pose maps model to camera, ``x_cam = R @ x_model + t``, t in millimetres; K is the
(3, 3) pinhole matrix, ``u = fx x / z + cx``, ``v = fy y / z + cy``; the pixel in row i, column j has
its centre at (u, v) = (j, i). A box ``(x0, y0, x1, y1)`` is in those continuous pixel coordinates
(a box tight around the pixels of columns a..b spans x0 = a - 0.5 .. x1 = b + 0.5).

Pipeline, per detection:

1. ROI: the square of side ``pad * max(x1 - x0, y1 - y0)`` centred on the box (pad 1.5, as in
   training), cropped to S x S (:func:`pymeshpose.data.crops.crop_roi`); ``A`` maps image pixels to
   ROI pixels and ``K_roi = A K`` (:mod:`pymeshpose.data.crops`).
2. Network (all ROIs of one object in one batch): mask probabilities and centroid heatmap (scale 0),
   the reconstructed mesh, ``R_a`` by Procrustes and the reconstruction residual (mm).
3. Centroid: the heatmap's sub-pixel peak (:func:`pymeshpose.models.localizer.decode_centroid`), in
   ROI pixels; in the image, ``c = A^-1 (u_roi, v_roi, 1)``.
4. Lifting (:func:`pymeshpose.geometry.lifting.lift_from_mask_box`, the one implementation shared with
   validation): ``R = R_c R_a``, ``t = d r`` with r the centroid's ray and d refined until the model,
   turned by R and placed at d, projects to a box whose diagonal equals that of the predicted mask's
   box (``mask > 0.5``, without its speckle: :func:`clean_masks`). The model's projected box is
   that of its convex hull's vertices (a perspective projection's extremes over a convex body are
   at its vertices).
5. Score (self-validation, paper section 5.2): the reconstruction residual r (mean distance, mm,
   between the reconstructed mesh and the canonical mesh rigidly aligned to it) mapped to (0, 1],

       score = exp(-r / (alpha * diameter)) * s_det,     alpha = 0.05 by default,

   times the detection score s_det when the detection has one (1 otherwise). A residual of 5% of
   the diameter gives 0.37 (times s_det).

Detections (``predict(..., detections=...)``) may be:

* ``None``: the estimator's detector runs (a :class:`pymeshpose.models.detector.CenterNetDetector`
  loaded with the checkpoints); without one, ``predict`` raises ValueError asking for detections.
* a list of dicts, each with ``"obj_id"`` (or ``"category_id"``, as in BOP's default detections),
  optional ``"score"``, and either ``"box"`` = (x0, y0, x1, y1) in the continuous coordinates
  above, or ``"bbox"`` = [x, y, w, h] in the COCO convention used by BOP's default detections
  files ((x, y) the top-left corner, integer coordinates on pixel edges), i.e. the box
  (x - 0.5, y - 0.5, x + w - 0.5, y + h - 0.5);
* an array (N, 5) ``[obj_id, x0, y0, x1, y1]`` or (N, 6) ``[..., score]``;
* a :class:`pymeshpose.models.detector.Detections`.

Detections of objects the estimator has no network for are ignored; an empty list gives an empty
result. Everything runs under ``torch.inference_mode``.
"""

from pymeshpose.geometry.boxes import coco_to_corners as coco_to_box
from pymeshpose.geometry.boxes import square_roi as roi_from_box
from pymeshpose.inference.estimator import PoseEstimator
from pymeshpose.inference.pose import SCORE_ALPHA, Pose, clean_masks
from pymeshpose.models.detections import parse_detections

__all__ = ["SCORE_ALPHA", "Pose", "PoseEstimator", "clean_masks", "coco_to_box", "parse_detections", "roi_from_box"]
