"""Evaluation: pose metrics per object, self-validation statistics, reports and pictures.

:func:`evaluate_poses` scores predictions against ground truth (no network needed);
:func:`run_evaluation` runs a :class:`pymeshpose.PoseEstimator` over a BOP split first (what
``pymeshpose eval`` does); :func:`write_report` writes the tables and plots.
"""

from pymeshpose.eval.evaluate import EvalObject, Evaluation, accuracy_curve, evaluate_poses, rank_correlation
from pymeshpose.eval.report import LMO_NAMES, PAPER_OCCLUSION_PROJ2D, detection_table, metrics_table, write_report

__all__ = [
    "EvalObject",
    "Evaluation",
    "LMO_NAMES",
    "PAPER_OCCLUSION_PROJ2D",
    "accuracy_curve",
    "detection_table",
    "evaluate_poses",
    "metrics_table",
    "rank_correlation",
    "write_report",
]
