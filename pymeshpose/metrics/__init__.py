"""Pose error metrics (BOP toolkit definitions, C++ core) and accuracy summaries (recall, AUC)."""

from pymeshpose.metrics.accuracy import (
    ADD_DIAMETER_FRACTION,
    AUC_MAX_THRESHOLD_MM,
    PROJ2D_THRESHOLD_PX,
    auc,
    recall,
    recall_at_diameter,
)
from pymeshpose.metrics.pose_error import (
    ModelIndex,
    add,
    add_s,
    adi,
    mspd,
    mssd,
    proj2d,
    rotation_error_deg,
    translation_error_mm,
)

__all__ = [
    "ADD_DIAMETER_FRACTION",
    "AUC_MAX_THRESHOLD_MM",
    "PROJ2D_THRESHOLD_PX",
    "ModelIndex",
    "add",
    "add_s",
    "adi",
    "auc",
    "mspd",
    "mssd",
    "proj2d",
    "recall",
    "recall_at_diameter",
    "rotation_error_deg",
    "translation_error_mm",
]
