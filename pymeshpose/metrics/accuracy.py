"""Accuracy of a set of pose errors: recall at a threshold, and the area under the accuracy curve.

With M errors e_1..e_M (one per ground-truth instance; a missed instance counts with e = inf):

    recall(e, th) = #{k : e_k < th} / M

the LINEMOD protocol's "correct pose" rate: ADD(-S) with th = 0.1 * diameter (mm, the
``recall_at_diameter`` default) and the 2D projection error with th = 5 px (``PROJ2D_THRESHOLD_PX``).

The YCB-Video AUC (PoseCNN, Xiang et al. RSS'18; the YCB_Video_toolbox ``VOCap``) is the area under
the accuracy curve acc(t) = #{k : e_k <= t} / M for t in [0, T] (T = 10 cm), divided by T. The
toolbox evaluates it as a step sum at the right end of each step: with d_1 <= ... <= d_m the sorted
errors <= T (errors > T count as failures) and d_0 = 0,

    AUC = (1/T) * [ sum_{k=1..m} (d_k - d_{k-1}) * k / M  +  (T - d_m) * m / M ]
        = (1 / (M T)) * [ sum_{k=1..m} (T - d_k) + d_m ],

i.e. the exact area plus d_m / (M T). ``auc`` reproduces that value.
"""

from __future__ import annotations

import numpy as np
import torch

# Thresholds of the usual protocols: ADD(-S) at 10% of the object diameter, 2D projection at 5 px,
# the YCB-Video AUC up to 10 cm.
ADD_DIAMETER_FRACTION = 0.1
PROJ2D_THRESHOLD_PX = 5.0
AUC_MAX_THRESHOLD_MM = 100.0


def _values(x, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    a = np.asarray(x)
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name}: expected real numbers, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if np.isnan(a).any():
        raise ValueError(f"{name}: expected no NaN, got NaN")
    if (a < 0).any():
        raise ValueError(f"{name}: expected values >= 0, got {a.min():g}")
    return a


def _errors(errors) -> np.ndarray:
    e = _values(errors, "errors")
    if e.ndim != 1:
        raise ValueError(f"errors: expected shape (M,), got {tuple(e.shape)}")
    if e.size == 0:
        raise ValueError("errors: expected at least one error, got shape (0,)")
    return e


def recall(errors, threshold):
    """Fraction of errors strictly below a threshold: ``#{k : e_k < threshold} / M``.

    Args:
        errors: (M,) errors >= 0 (inf allowed: a missed instance), in the threshold's unit.
        threshold: a number >= 0, or (T,) thresholds.

    Returns:
        float, or (T,) float64 numpy array for an array of thresholds.
    """
    e = _errors(errors)
    th = _values(threshold, "threshold")
    if th.ndim > 1:
        raise ValueError(f"threshold: expected a number or shape (T,), got {tuple(th.shape)}")
    rate = (e[:, None] < th.reshape(1, -1)).mean(axis=0)
    return float(rate[0]) if th.ndim == 0 else rate


def recall_at_diameter(errors, diameter, fraction: float = ADD_DIAMETER_FRACTION) -> float:
    """ADD(-S) recall: fraction of errors below ``fraction * diameter`` (LINEMOD: 10%).

    Args:
        errors: (M,) ADD or ADI errors, mm (inf allowed).
        diameter: the object's diameter, mm (BOP ``models_info.json``), a number or (M,) (one per
            error, when the errors mix objects); > 0.
        fraction: threshold as a fraction of the diameter, > 0.

    Returns:
        float in [0, 1].
    """
    e = _errors(errors)
    d = _values(diameter, "diameter")
    if d.ndim > 1 or (d.ndim == 1 and d.shape != e.shape):
        raise ValueError(
            f"diameter: expected a number or shape {tuple(e.shape)} (that of errors), got {tuple(d.shape)}"
        )
    if not (np.isfinite(d).all() and (d > 0).all()):
        raise ValueError("diameter: expected finite values > 0")
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction < np.inf:
        raise ValueError(f"fraction: expected a number > 0, got {fraction!r}")
    return float((e < fraction * d).mean())


def auc(errors, max_threshold: float = AUC_MAX_THRESHOLD_MM) -> float:
    """Area under the accuracy-threshold curve on [0, max_threshold], normalised to [0, 1] (YCB-Video).

    The toolbox's VOCap value (module docstring): errors above ``max_threshold`` (inf included)
    count as failures.

    Args:
        errors: (M,) errors >= 0, e.g. ADD or ADI in mm (inf allowed).
        max_threshold: T > 0, the errors' unit (100 mm, the YCB-Video 10 cm).

    Returns:
        float in [0, 1].
    """
    e = _errors(errors)
    if isinstance(max_threshold, bool) or not isinstance(max_threshold, (int, float)) or not 0 < max_threshold < np.inf:
        raise ValueError(f"max_threshold: expected a finite number > 0, got {max_threshold!r}")
    T = float(max_threshold)
    d = np.sort(e[e <= T])
    m, M = d.size, e.size
    if m == 0:
        return 0.0
    steps = np.diff(d, prepend=0.0)
    area = np.sum(steps * (np.arange(1, m + 1) / M)) + (T - d[-1]) * (m / M)
    return float(area / T)
