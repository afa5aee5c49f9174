"""Pose evaluation: predictions against ground truth, per object, as in the paper's tables.

:func:`evaluate_poses` is pure Python on arrays (no network): ``pymeshpose eval`` runs the estimator,
then calls it. Metrics (section 4.2 of the paper; errors from :mod:`pymeshpose.metrics`):

* ADD (ADI for symmetric objects), mm: mean distance between the model points in the two poses
  (ADI: to the nearest point). Correct when below ``add_threshold`` x diameter (10%).
* 2D projection, px: mean distance between the projected model points. Correct below
  ``proj_threshold`` (5 px).
* AUC of ADD(-S): area under the accuracy-threshold curve for thresholds in [0, X] (X =
  ``auc_max``, 100 mm), normalised by X, so 1 is perfect; the YCB-Video toolbox's value
  (:func:`pymeshpose.metrics.auc`).
* Rotation error, degrees: the angle of R_est^T R_gt S, the smallest over the object's symmetry
  rotations S (identity first). Translation error, mm: ||t_est - t_gt||.

Matching. Ground-truth instances are the targets (e.g. BOP's test_targets_bop19 selection). Per
image and object, predictions are taken in decreasing score; each takes the unmatched ground-truth
instance of that object with the smallest ADD(-S) error. A target without a prediction counts as
incorrect in every recall (its errors are +inf, AUC term 0) and is left out of the mean errors;
predictions left over (false positives) are counted but not scored, as in the paper's metrics.

Self-validation (section 5.2): the Spearman rank correlation between the score and the rotation
error (a useful score is negatively correlated), and the mean errors per band of the standardised
reconstruction residual z = (r - mean_obj(r)) / std_obj(r) (standardised per object, then pooled).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from pymeshpose.metrics.accuracy import ADD_DIAMETER_FRACTION, AUC_MAX_THRESHOLD_MM, PROJ2D_THRESHOLD_PX

__all__ = [
    "EvalObject",
    "Evaluation",
    "RESIDUAL_BANDS",
    "accuracy_curve",
    "evaluate_poses",
    "rank_correlation",
    "residual_bands",
]

#: Edges of the bands of standardised residual z (in standard deviations): the paper's histogram
#: contrasts the top and bottom ~16% (|z| > 1) with the middle.
RESIDUAL_BANDS = (-math.inf, -1.0, -0.5, 0.0, 0.5, 1.0, math.inf)


@dataclass(frozen=True, eq=False)
class EvalObject:
    """What the metrics need of an object.

    Attributes:
        obj_id: the object's id.
        points: (N, 3) float64, mm, model frame (e.g. the model's vertices).
        diameter: mm.
        symmetric: whether ADI replaces ADD (objects with symmetries, marked * in the paper).
        symmetries: (S, 3, 3) float64 symmetry rotations, identity first ((1, 3, 3) identity if none).
        name: for tables.
    """

    obj_id: int
    points: np.ndarray
    diameter: float
    symmetric: bool = False
    symmetries: np.ndarray = field(default_factory=lambda: np.eye(3)[None])
    name: str = ""

    @cached_property
    def index(self):
        """The :class:`pymeshpose.metrics.ModelIndex` of the points (built on first use)."""
        from pymeshpose.metrics import ModelIndex

        return ModelIndex(np.ascontiguousarray(self.points, dtype=np.float64))

    @classmethod
    def from_model(cls, model, name: str = "") -> "EvalObject":
        """From a :class:`pymeshpose.data.objects.ObjectModel` (its vertices, diameter and symmetries)."""
        return cls(
            obj_id=int(model.obj_id),
            points=np.ascontiguousarray(model.vertices, dtype=np.float64),
            diameter=float(model.diameter),
            symmetric=bool(model.is_symmetric),
            symmetries=np.ascontiguousarray(model.symmetries[:, :3, :3], dtype=np.float64),
            name=name,
        )


@dataclass
class Evaluation:
    """The result of :func:`evaluate_poses`.

    Attributes:
        instances: one dict per ground-truth instance: scene_id, im_id, obj_id, inst_id, found (bool),
            add_mm (ADD, or ADI for symmetric objects), proj_px, rot_deg, trans_mm (+inf when not
            found), apart (1.0 where the bounding spheres do not overlap, or not found: never
            ADD(-S)-correct, as the BOP toolkit scores it), score and residual (NaN when not found or
            not given), residual_z (the standardised residual, NaN when unknown), add_correct,
            proj_correct.
        per_object: {obj_id: metrics} (see :func:`_summarise`).
        mean: the metrics averaged over objects (the paper's "Average" row).
        self_validation: {"spearman_score_rot", "spearman_residual_rot", "bands": [...]}.
        false_positives: predictions matched to no ground-truth instance.
        settings: the thresholds used.
    """

    instances: list[dict]
    per_object: dict[int, dict]
    mean: dict
    self_validation: dict
    false_positives: int
    settings: dict

    def to_dict(self) -> dict:
        """JSON-ready dict (infinities as None)."""
        return _jsonable(
            {
                "settings": self.settings,
                "per_object": {str(k): v for k, v in self.per_object.items()},
                "mean": self.mean,
                "self_validation": self.self_validation,
                "false_positives": self.false_positives,
                "instances": self.instances,
            }
        )


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _as_pose(d: Mapping, where: str) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(d["R"], dtype=np.float64)
    t = np.asarray(d["t"], dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,):
        raise ValueError(f"{where}: expected R (3, 3) and t (3,), got {R.shape} and {t.shape}")
    if not (np.isfinite(R).all() and np.isfinite(t).all()):
        raise ValueError(f"{where}: expected finite R and t, got NaN or inf")
    return R, t


def pose_errors(
    obj: EvalObject, R: np.ndarray, t: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray, K: np.ndarray
) -> dict[str, np.ndarray]:
    """Errors of P estimated poses against P ground-truth poses of one object.

    Args:
        obj: the object.
        R, R_gt: (P, 3, 3); t, t_gt: (P, 3) mm; K: (P, 3, 3) intrinsics of each pose's image.

    Returns:
        {"add_mm" (ADI if ``obj.symmetric``), "proj_px", "rot_deg", "trans_mm"}: (P,) float64 each;
        "apart": (P,) float64, 1 where the two bounding spheres do not overlap (``|t - t_gt| >=
        diameter``), where the BOP toolkit's eval_calc_errors sets ADD(-S) to +inf: such an
        estimate is never ADD(-S)-correct (the value itself is kept, for means and plots).
    """
    from pymeshpose import metrics

    if len(R) == 0:
        empty = np.zeros(0)
        return {"add_mm": empty, "proj_px": empty, "rot_deg": empty, "trans_mm": empty, "apart": empty}
    R, t, R_gt, t_gt, K = (np.ascontiguousarray(a, dtype=np.float64) for a in (R, t, R_gt, t_gt, K))
    index = obj.index
    rot = np.min([metrics.rotation_error_deg(R_gt @ S, R) for S in obj.symmetries], axis=0)
    return {
        "add_mm": np.asarray(metrics.add_s(index, R_gt, t_gt, R, t, symmetric=bool(obj.symmetric)), np.float64),
        "apart": (np.linalg.norm(t - t_gt, axis=1) >= obj.diameter).astype(np.float64),
        "proj_px": np.asarray(metrics.proj2d(index, K, R_gt, t_gt, R, t), np.float64),
        "rot_deg": np.asarray(rot, np.float64),
        "trans_mm": np.asarray(metrics.translation_error_mm(t_gt, t), np.float64),
    }


def accuracy_curve(errors: Sequence[float], thresholds: Sequence[float]) -> np.ndarray:
    """acc(x) = fraction of errors < x, for each threshold x (errors may hold +inf)."""
    e = np.sort(np.asarray(errors, dtype=np.float64))
    if e.size == 0:
        return np.zeros(len(thresholds))
    return np.searchsorted(e, np.asarray(thresholds, dtype=np.float64), side="left") / e.size


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties getting their average rank."""
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x))
    xs = x[order]
    start = 0
    for end in range(1, len(x) + 1):
        if end == len(x) or xs[end] != xs[start]:
            ranks[order[start:end]] = 0.5 * (start + end - 1) + 1.0
            start = end
    return ranks


def rank_correlation(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rank correlation of two samples (Pearson's r of the ranks, ties averaged).

    Pairs where either value is not finite are dropped. NaN with fewer than 3 pairs or a constant
    sample.
    """
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"x, y: expected two 1-D samples of one length, got {a.shape} and {b.shape}")
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    if a.size < 3:
        return math.nan
    ra, rb = _ranks(a), _ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = math.sqrt(float((ra * ra).sum() * (rb * rb).sum()))
    return float((ra * rb).sum() / den) if den > 0 else math.nan


def residual_bands(
    z: Sequence[float],
    rot_deg: Sequence[float],
    add_rel: Sequence[float],
    add_correct: Sequence[bool],
    edges: Sequence[float] = RESIDUAL_BANDS,
) -> list[dict]:
    """Mean pose errors per band of standardised residual (the paper's Fig. 6 histogram).

    Args:
        z: standardised residuals; rot_deg: rotation errors; add_rel: ADD(-S) / diameter;
        add_correct: ADD(-S) correctness; one entry per found instance.
        edges: increasing band edges (-inf and inf allowed).

    Returns:
        one dict per band: low, high, count, mean_rot_deg, mean_add_rel, add_recall (NaN if empty).
    """
    z, rot, rel = (np.asarray(a, dtype=np.float64) for a in (z, rot_deg, add_rel))
    ok = np.asarray(add_correct, dtype=bool)
    bands = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (z >= lo) & (z < hi)
        n = int(sel.sum())
        bands.append(
            {
                "low": lo,
                "high": hi,
                "count": n,
                "mean_rot_deg": float(rot[sel].mean()) if n else math.nan,
                "mean_add_rel": float(rel[sel].mean()) if n else math.nan,
                "add_recall": float(ok[sel].mean()) if n else math.nan,
            }
        )
    return bands


def _summarise(rows: list[dict], obj: EvalObject, auc_max: float) -> dict:
    """Per-object metrics: count, found, add_recall, proj_recall, auc, mean_rot_deg, mean_trans_mm,
    median_rot_deg, mean_add_mm (fractions in [0, 1]; means over found instances)."""
    from pymeshpose import metrics

    n = len(rows)
    found = [r for r in rows if r["found"]]
    # the AUC's curve counts as the toolkit does: ADD(-S) +inf where the bounding spheres are apart
    add = np.array([math.inf if r["apart"] else r["add_mm"] for r in rows], dtype=np.float64)

    def mean(key: str, f=np.mean) -> float:
        return float(f([r[key] for r in found])) if found else math.nan

    return {
        "obj_id": obj.obj_id,
        "name": obj.name,
        "symmetric": obj.symmetric,
        "diameter": obj.diameter,
        "count": n,
        "found": len(found),
        "add_recall": float(np.mean([r["add_correct"] for r in rows])) if n else math.nan,
        "proj_recall": float(np.mean([r["proj_correct"] for r in rows])) if n else math.nan,
        "auc": metrics.auc(add, auc_max) if n else math.nan,
        "mean_add_mm": mean("add_mm"),
        "mean_proj_px": mean("proj_px"),
        "mean_rot_deg": mean("rot_deg"),
        "median_rot_deg": mean("rot_deg", np.median),
        "mean_trans_mm": mean("trans_mm"),
    }


def _nanmean(values) -> float:
    """np.nanmean without its warning: NaN where every value is NaN (no object found anything)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[~np.isnan(v)]
    return float(v.mean()) if v.size else math.nan


def evaluate_poses(
    predictions: Iterable[Mapping],
    ground_truth: Iterable[Mapping],
    objects: Mapping[int, EvalObject] | Sequence[EvalObject],
    *,
    add_threshold: float = ADD_DIAMETER_FRACTION,
    proj_threshold: float = PROJ2D_THRESHOLD_PX,
    auc_max: float = AUC_MAX_THRESHOLD_MM,
) -> Evaluation:
    """Scores pose predictions against ground truth (module docstring for the metrics and matching).

    Args:
        predictions: dicts with scene_id, im_id, obj_id, R (3, 3), t (3,) mm, and optionally score
            (default 1) and residual (mm, the reconstruction residual, for the self-validation).
        ground_truth: the target instances, dicts with scene_id, im_id, obj_id, R, t, K (3, 3), and
            optionally inst_id (default: the order within the image).
        objects: the :class:`EvalObject` of every obj_id in ``ground_truth``.
        add_threshold: ADD(-S) threshold as a fraction of the diameter.
        proj_threshold: 2D projection threshold, pixels.
        auc_max: largest ADD(-S) threshold of the AUC, mm.

    Returns:
        :class:`Evaluation`.

    Raises:
        ValueError: malformed poses, an object missing from ``objects``, bad thresholds.
    """
    if isinstance(objects, Mapping):
        objs = {int(k): v for k, v in objects.items()}
    else:
        objs = {int(o.obj_id): o for o in objects}
    for name, value in (("add_threshold", add_threshold), ("proj_threshold", proj_threshold), ("auc_max", auc_max)):
        if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
            raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")

    gts: dict[tuple[int, int, int], list[dict]] = {}
    for k, g in enumerate(ground_truth):
        key = (int(g["scene_id"]), int(g["im_id"]), int(g["obj_id"]))
        if key[2] not in objs:
            raise ValueError(f"objects: no EvalObject for obj_id {key[2]} (ground truth {k})")
        R, t = _as_pose(g, f"ground_truth[{k}]")
        K = np.asarray(g["K"], dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"ground_truth[{k}]: expected K (3, 3), got {K.shape}")
        entry = {"R": R, "t": t, "K": K, "inst_id": int(g.get("inst_id", len(gts.get(key, []))))}
        gts.setdefault(key, []).append(entry)
    preds: dict[tuple[int, int, int], list[dict]] = {}
    for k, p in enumerate(predictions):
        key = (int(p["scene_id"]), int(p["im_id"]), int(p["obj_id"]))
        R, t = _as_pose(p, f"predictions[{k}]")
        preds.setdefault(key, []).append(
            {"R": R, "t": t, "score": float(p.get("score", 1.0)), "residual": float(p.get("residual", math.nan))}
        )

    # every (prediction, ground truth) pair of an image and object, batched per object over all images
    pairs: dict[int, list[tuple[dict, dict]]] = {}
    for key in gts:
        for c in preds.get(key, []):
            pairs.setdefault(key[2], []).extend((c, g) for g in gts[key])
    errors: dict[tuple[int, int], dict[str, float]] = {}
    for obj_id, items in pairs.items():
        err = pose_errors(
            objs[obj_id],
            np.stack([c["R"] for c, _ in items]),
            np.stack([c["t"] for c, _ in items]),
            np.stack([g["R"] for _, g in items]),
            np.stack([g["t"] for _, g in items]),
            np.stack([g["K"] for _, g in items]),
        )
        for k, (c, g) in enumerate(items):
            errors[(id(c), id(g))] = {name: float(v[k]) for name, v in err.items()}

    rows: list[dict] = []
    false_positives = sum(len(v) for k, v in preds.items() if k not in gts)
    for key in sorted(gts):
        gt_list, cands = gts[key], sorted(preds.get(key, []), key=lambda p: -p["score"])
        obj = objs[key[2]]
        assigned: dict[int, tuple[dict, dict[str, float]]] = {}
        for i, cand in enumerate(cands):
            free = [j for j in range(len(gt_list)) if j not in assigned]
            if not free:
                false_positives += len(cands) - i
                break
            j = min(free, key=lambda j: errors[(id(cand), id(gt_list[j]))]["add_mm"])
            assigned[j] = (cand, errors[(id(cand), id(gt_list[j]))])
        for j, g in enumerate(gt_list):
            row = {"scene_id": key[0], "im_id": key[1], "obj_id": key[2], "inst_id": g["inst_id"]}
            if j in assigned:
                cand, e = assigned[j]
                row.update(found=True, **e, score=cand["score"], residual=cand["residual"])
            else:
                row.update(
                    found=False,
                    apart=1.0,
                    add_mm=math.inf,
                    proj_px=math.inf,
                    rot_deg=math.inf,
                    trans_mm=math.inf,
                    score=math.nan,
                    residual=math.nan,
                )
            row["add_correct"] = bool(row["add_mm"] < add_threshold * obj.diameter and not row["apart"])
            row["proj_correct"] = bool(row["proj_px"] < proj_threshold)
            rows.append(row)

    per_object = {}
    for obj_id in sorted({r["obj_id"] for r in rows}):
        per_object[obj_id] = _summarise([r for r in rows if r["obj_id"] == obj_id], objs[obj_id], auc_max)
    keys = (
        "add_recall",
        "proj_recall",
        "auc",
        "mean_rot_deg",
        "median_rot_deg",
        "mean_trans_mm",
        "mean_add_mm",
        "mean_proj_px",
    )
    mean = {k: _nanmean([m[k] for m in per_object.values()]) for k in keys}
    mean.update(count=len(rows), found=sum(r["found"] for r in rows), objects=len(per_object))
    return Evaluation(
        instances=rows,
        per_object=per_object,
        mean=mean,
        self_validation=_self_validation(rows, objs),
        false_positives=int(false_positives),
        settings={"add_threshold": add_threshold, "proj_threshold": proj_threshold, "auc_max": auc_max},
    )


def _self_validation(rows: list[dict], objs: Mapping[int, EvalObject]) -> dict:
    """Spearman correlations and residual bands; also sets each row's "residual_z" (NaN if unknown)."""
    for r in rows:
        r["residual_z"] = math.nan
    found = [r for r in rows if r["found"]]
    z = np.full(len(found), math.nan)
    for obj_id in {r["obj_id"] for r in found}:
        idx = [k for k, r in enumerate(found) if r["obj_id"] == obj_id]
        res = np.array([found[k]["residual"] for k in idx])
        good = np.isfinite(res)
        if good.sum() >= 2 and res[good].std() > 0:
            z[idx] = (res - res[good].mean()) / res[good].std()
    for r, value in zip(found, z):
        r["residual_z"] = float(value)
    rot = np.array([r["rot_deg"] for r in found])
    rel = np.array([r["add_mm"] / objs[r["obj_id"]].diameter for r in found])
    ok = np.array([r["add_correct"] for r in found], dtype=bool)
    keep = np.isfinite(z)
    return {
        "spearman_score_rot": rank_correlation([r["score"] for r in found], rot) if found else math.nan,
        "spearman_residual_rot": rank_correlation([r["residual"] for r in found], rot) if found else math.nan,
        "bands": residual_bands(z[keep], rot[keep], rel[keep], ok[keep]),
    }
