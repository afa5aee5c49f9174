"""BOP19 scoring: average recall (AR) of VSD, MSSD and MSPD, as the BOP toolkit scores a results CSV.

:func:`score_estimates` scores any method's estimates (the rows of a BOP19 results CSV,
:func:`pymeshpose.data.bop.load_bop_results`) against a BOP split's ground truth; ``pymeshpose
score`` and ``pymeshpose eval`` call it. It follows the BOP toolkit's ``eval_bop19_pose.py``
(``eval_calc_errors.py``, ``eval_calc_scores.py``, ``pose_matching.py``, ``score.py``):

1. **Targets** (``test_targets_bop19.json``): per image and object, ``inst_count`` instances. Only
   target (image, object) pairs are scored; of their estimates, sorted by score (stable: ties keep
   file order), the first ``inst_count`` are kept (``n_top = -1``). Other estimates are ignored.
2. **Valid ground truth**: per target image, its instances sorted by visible fraction (stable); an
   instance is valid when its object is a target of the image and fewer than ``inst_count``
   instances of that object were taken before it (the ``inst_count`` most visible ones).
3. **Errors** of each kept estimate against every instance of its object in the image, on the
   vertices of ``models_eval/`` with its ``models_info.json`` (diameter, symmetries, continuous ones
   discretised with ``max_sym_disc_step`` 0.01): MSSD and MSPD (:func:`pymeshpose.metrics.mssd`,
   :func:`~pymeshpose.metrics.mspd`), ADD(-S) (ADI for objects with symmetries) and the 2D projection
   error; VSD (:mod:`pymeshpose.eval.vsd`) where the split has depth images. MSSD and ADD(-S) are
   +inf when the two bounding spheres do not overlap (``|t_est - t_gt| >= diameter``), VSD is 1
   when their projections do not.
4. **Matching**, per error and threshold, per image and object: the estimates in order of score each
   take the valid, still unmatched instance with the lowest error strictly below the threshold
   (ties: the lower instance id). Thresholds: MSSD 0.05..0.5 x diameter, MSPD 5..50 px x 640 / the
   dataset's image width, VSD 0.05..0.5 for each tau 0.05..0.5 (x diameter, delta 15 mm; 5 mm for
   ITODD); ADD(-S) 0.1 x diameter, 2D projection 5 px.
5. **Recall** = matched valid instances / valid instances, pooled over the dataset (a missed target
   counts as a failure); AR of an error = the mean recall over its thresholds (VSD: over the 10 x 10
   pairs); AR = the mean of AR_VSD, AR_MSSD, AR_MSPD. Without depth AR_VSD and AR are None, and
   ``ar_mssd_mspd`` is the mean of the two others (not the leaderboard's AR).

Per object the same recalls are computed over that object's valid instances.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from pymeshpose.metrics.accuracy import ADD_DIAMETER_FRACTION, PROJ2D_THRESHOLD_PX

__all__ = [
    "MSPD_THRESHOLDS_PX",
    "MSSD_THRESHOLDS",
    "VSD_TAUS",
    "VSD_THRESHOLDS",
    "ScoreObject",
    "load_score_objects",
    "score_estimates",
    "scores_table",
]

#: MSSD thresholds, as fractions of the object's diameter.
MSSD_THRESHOLDS = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
#: MSPD thresholds in pixels of a 640-pixel-wide image (scaled by 640 / the dataset's width).
MSPD_THRESHOLDS_PX = tuple(float(x) for x in np.arange(5, 51, 5))
#: VSD's misalignment tolerances tau, as fractions of the diameter, and its correctness thresholds.
VSD_TAUS = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
VSD_THRESHOLDS = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
#: VSD's visibility tolerance delta in mm, per dataset (the toolkit's ``vsd_deltas``); 15 mm otherwise.
VSD_DELTAS = {"itodd": 5.0}
#: ADD(-S) threshold (fraction of the diameter) and 2D projection threshold (px) of the extra recalls.
ADD_S_THRESHOLD = ADD_DIAMETER_FRACTION
PROJ_THRESHOLD_PX = PROJ2D_THRESHOLD_PX


@dataclass(frozen=True, eq=False)
class ScoreObject:
    """What scoring needs of an object: its ``models_eval`` model.

    Attributes:
        obj_id: the object. points: (N, 3) float64 vertices, mm. faces: (F, 3) int64 (for VSD).
        diameter: mm. symmetries: (S, 4, 4) float64 transforms, identity first.
        symmetric: whether the object has symmetries (ADI replaces ADD).
    """

    obj_id: int
    points: np.ndarray
    faces: np.ndarray
    diameter: float
    symmetries: np.ndarray
    symmetric: bool


def load_score_objects(dataset_dir, obj_ids: Sequence[int]) -> dict[int, ScoreObject]:
    """The :class:`ScoreObject` of each object, from ``<dataset_dir>/models_eval`` (else ``models``).

    The diameter and the symmetries come from that folder's models_info.json, as the toolkit reads
    them (discrete rotation blocks re-orthonormalised, a change below 1e-6).
    """
    from pymeshpose.data.objects import ObjectModel

    dataset_dir = Path(dataset_dir)
    folder = dataset_dir / "models_eval"
    if not folder.is_dir():
        folder = dataset_dir / "models"
    out = {}
    for o in sorted({int(o) for o in obj_ids}):
        m = ObjectModel.from_bop(folder, o, repair=False)
        out[o] = ScoreObject(
            o,
            np.ascontiguousarray(m.vertices, np.float64),
            np.ascontiguousarray(m.faces, np.int64),
            float(m.diameter),
            np.ascontiguousarray(m.symmetries, np.float64),
            bool(m.is_symmetric),
        )
    return out


def _valid_instances(instances, targets_of_image: Mapping[int, int]) -> np.ndarray:
    """The toolkit's ``visib_gt_min = -1`` rule: the ``inst_count`` most visible instances per target object."""
    order = sorted(range(len(instances)), key=lambda k: -(instances[k].visib_fract or 0.0))  # stable
    taken: dict[int, int] = {}
    valid = np.zeros(len(instances), bool)
    for k in order:
        o = instances[k].obj_id
        if o in targets_of_image and taken.get(o, 0) < targets_of_image[o]:
            valid[k] = True
            taken[o] = taken.get(o, 0) + 1
    return valid


def _matched_counts(errors: np.ndarray, valid: np.ndarray, thresholds: Sequence[float]) -> np.ndarray:
    """Greedy matching of one image and object, per threshold: the estimates (rows, by decreasing
    score) each take the valid, unmatched instance (column) of lowest error < threshold (ties: the
    lower column). Returns the number of matched valid instances per threshold, (T,) int."""
    thresholds = np.asarray(thresholds, np.float64)
    if errors.shape[0] == 0 or not valid.any():
        return np.zeros(len(thresholds), np.int64)
    if errors.shape[0] == 1:
        return (errors[0, valid].min() < thresholds).astype(np.int64)
    out = np.zeros(len(thresholds), np.int64)
    for k, th in enumerate(thresholds):
        taken = np.zeros(errors.shape[1], bool)
        for row in errors:
            free = np.flatnonzero(valid & ~taken & (row < th))
            if free.size:
                taken[free[np.argmin(row[free])]] = True  # argmin: the first of equal errors
        out[k] = int(taken.sum())
    return out


@dataclass
class _Group:
    """One target (image, object): its kept estimates and the object's instances in the image."""

    scene_id: int
    im_id: int
    obj_id: int
    gt_ids: np.ndarray  # (G,) instance ids of the object in the image
    valid: np.ndarray  # (G,) bool
    errors: dict  # name -> (E, G) float64, or (E, G, T) for VSD


def score_estimates(
    estimates: Sequence[Mapping[str, Any]],
    bop_root,
    dataset: str,
    split: str = "test",
    targets=None,
    *,
    vsd: bool | None = None,
    objects: Mapping[int, ScoreObject] | None = None,
    obj_ids: Sequence[int] | None = None,
    images: Sequence[tuple[int, int]] | None = None,
) -> dict[str, Any]:
    """BOP19 scores of pose estimates (module docstring).

    Args:
        estimates: rows as :func:`pymeshpose.data.bop.load_bop_results` returns them
            ({"scene_id", "im_id", "obj_id", "score", "R" (3, 3), "t" (3,) mm}).
        bop_root, dataset, split: the BOP split with the ground truth (scene_gt.json,
            scene_gt_info.json, scene_camera.json; depth images for VSD).
        targets: a targets file; None: ``<root>/<dataset>/test_targets_bop19.json``.
        vsd: compute VSD: None (default) where every target image has a depth image; False: never;
            True: always (ValueError where an image has none).
        objects: the objects' :class:`ScoreObject`; None: :func:`load_score_objects` of the dataset.
        obj_ids, images: score only the targets of these objects / these (scene_id, im_id) images
            (e.g. what an evaluation of some objects or images covered); None: every target.

    Returns:
        {"ar", "ar_vsd", "ar_mssd", "ar_mspd", "ar_mssd_mspd", "add_s_recall", "proj_recall",
        "per_object": {obj_id: the same keys and "targets"}, "targets": number of valid instances,
        "estimates": rows given, "scored": estimates kept, "vsd": "computed" or why not,
        "dataset", "split", "targets_file", "image_width"}. Recalls in [0, 1]; None where undefined.
    """
    from pymeshpose.data.bop import BopDataset, load_camera

    dataset_dir = Path(bop_root) / dataset
    targets_path = dataset_dir / "test_targets_bop19.json" if targets is None else Path(targets)
    by_image = _targets_by_image(targets_path, obj_ids, images)
    ds = BopDataset(bop_root, dataset, split)
    _check_target_images(ds, by_image, targets_path)
    width = int(load_camera(dataset_dir / "camera.json")["width"])
    objs = (
        dict(objects)
        if objects is not None
        else load_score_objects(dataset_dir, sorted({o for v in by_image.values() for o in v}))
    )
    grouped = _estimates_by_target(estimates)
    gt_images = {key: ds.image(*key) for key in sorted(by_image)}
    use_vsd = _use_vsd(vsd, gt_images, ds)
    groups, kept = _target_groups(estimates, grouped, gt_images, by_image, objs)
    _add_pair_errors(groups, kept, estimates, gt_images, objs)
    if use_vsd:
        _add_vsd_errors(groups, kept, estimates, gt_images, objs, VSD_DELTAS.get(dataset, 15.0))
    _add_scaled_errors(groups, objs, 640.0 / width)

    scored_ids = sorted({g.obj_id for g in groups})
    n_valid = {o: int(sum(g.valid.sum() for g in groups if g.obj_id == o)) for o in scored_ids}
    total = sum(n_valid.values())
    recalls = _recalls(groups, _threshold_setups(use_vsd), n_valid)
    return {
        **_recall_summary(recalls, "all", use_vsd),
        "per_object": {o: {**_recall_summary(recalls, o, use_vsd), "targets": n_valid[o]} for o in scored_ids},
        "targets": total,
        "estimates": len(estimates),
        "scored": sum(len(k) for k in kept),
        "vsd": "computed" if use_vsd else f"absent: {ds.split_dir} has no depth images",
        "dataset": dataset,
        "split": split,
        "targets_file": str(targets_path),
        "image_width": width,
    }


def _targets_by_image(
    targets_path: Path, obj_ids: Sequence[int] | None, images: Sequence[tuple[int, int]] | None
) -> dict[tuple[int, int], dict[int, int]]:
    """The targets of ``targets_path`` (only of ``obj_ids`` / in ``images`` where given), per image.

    Returns:
        {(scene_id, im_id): {obj_id: inst_count}}.

    Raises:
        ValueError: no target is left.
    """
    from pymeshpose.data.bop import load_targets

    target_list = load_targets(targets_path)
    if obj_ids is not None:
        wanted = {int(o) for o in obj_ids}
        target_list = [t for t in target_list if t["obj_id"] in wanted]
    if images is not None:
        chosen = {(int(a), int(b)) for a, b in images}
        target_list = [t for t in target_list if (t["scene_id"], t["im_id"]) in chosen]
    if not target_list:
        raise ValueError(
            f"targets: no target of {targets_path} left to score (obj_ids {obj_ids}, images given: "
            f"{images is not None})"
        )
    by_image: dict[tuple[int, int], dict[int, int]] = {}
    for t in target_list:
        by_image.setdefault((t["scene_id"], t["im_id"]), {})[t["obj_id"]] = t["inst_count"]
    return by_image


def _check_target_images(ds, by_image: Mapping[tuple[int, int], Any], targets_path: Path) -> None:
    """Raises ValueError where a target image is not in the split ``ds``."""
    known = set(ds.image_keys)
    missing = [k for k in by_image if k not in known]
    if missing:
        raise ValueError(
            f"targets: {targets_path} names images that {ds.split_dir} does not hold, e.g. "
            f"scene {missing[0][0]}, image {missing[0][1]}"
        )


def _estimates_by_target(estimates: Sequence[Mapping[str, Any]]) -> dict[tuple[int, int, int], list[int]]:
    """The indices of the estimates of each (scene_id, im_id, obj_id), in file order."""
    grouped: dict[tuple[int, int, int], list[int]] = {}
    for k, e in enumerate(estimates):
        grouped.setdefault((int(e["scene_id"]), int(e["im_id"]), int(e["obj_id"])), []).append(k)
    return grouped


def _use_vsd(vsd: bool | None, gt_images: Mapping[tuple[int, int], Any], ds) -> bool:
    """Whether to compute VSD (see :func:`score_estimates`' ``vsd``).

    Raises:
        ValueError: ``vsd`` is True and a target image has no depth image.
    """
    if vsd is None:
        return all(img.depth_path is not None for img in gt_images.values())
    if vsd:
        lacking = [k for k, img in gt_images.items() if img.depth_path is None]
        if lacking:
            raise ValueError(f"vsd: {ds.split_dir} has no depth image for scene {lacking[0][0]}, image {lacking[0][1]}")
    return bool(vsd)


def _target_groups(
    estimates: Sequence[Mapping[str, Any]],
    grouped: Mapping[tuple[int, int, int], list[int]],
    gt_images: Mapping[tuple[int, int], Any],
    by_image: Mapping[tuple[int, int], Mapping[int, int]],
    objs: Mapping[int, ScoreObject],
) -> tuple[list[_Group], list[list[int]]]:
    """One :class:`_Group` per target (image, object), without errors, and the indices of its kept estimates.

    Kept: the ``inst_count`` estimates of highest score (stable: ties keep file order).

    Raises:
        ValueError: a target object has no :class:`ScoreObject`.
    """
    groups: list[_Group] = []
    kept: list[list[int]] = []
    for key, img in gt_images.items():
        valid_all = _valid_instances(img.instances, by_image[key])
        for obj_id, count in sorted(by_image[key].items()):
            if obj_id not in objs:
                raise ValueError(f"objects: no model of object {obj_id} (a target of scene {key[0]}, image {key[1]})")
            rows = grouped.get((key[0], key[1], obj_id), [])
            kept.append(sorted(rows, key=lambda k: -float(estimates[k]["score"]))[:count])  # stable
            gt_ids = np.array([i.inst_id for i in img.instances if i.obj_id == obj_id], np.int64)
            groups.append(_Group(key[0], key[1], obj_id, gt_ids, valid_all[gt_ids], {}))
    return groups, kept


def _add_pair_errors(
    groups: Sequence[_Group],
    kept: Sequence[list[int]],
    estimates: Sequence[Mapping[str, Any]],
    gt_images: Mapping[tuple[int, int], Any],
    objs: Mapping[int, ScoreObject],
) -> None:
    """Sets each group's MSSD, MSPD, ADD(-S) and 2D projection errors, (E, G) each (:func:`_pair_errors`)."""
    # every (estimate, instance) pair of an object in one call per error: the core threads over them
    for obj_id in sorted({g.obj_id for g in groups}):
        mine = [k for k, g in enumerate(groups) if g.obj_id == obj_id]
        pairs = [
            (estimates[e], gt_images[(groups[k].scene_id, groups[k].im_id)], int(gt))
            for k in mine
            for e in kept[k]
            for gt in groups[k].gt_ids
        ]
        errors = _pair_errors(objs[obj_id], pairs)
        start = 0
        for k in mine:
            n_e, n_g = len(kept[k]), len(groups[k].gt_ids)
            groups[k].errors = {n: a[start : start + n_e * n_g].reshape(n_e, n_g) for n, a in errors.items()}
            start += n_e * n_g


def _add_vsd_errors(
    groups: Sequence[_Group],
    kept: Sequence[list[int]],
    estimates: Sequence[Mapping[str, Any]],
    gt_images: Mapping[tuple[int, int], Any],
    objs: Mapping[int, ScoreObject],
    delta: float,
) -> None:
    """Sets each group's VSD errors, (E, G, T) for the T tolerances :data:`VSD_TAUS`; ``delta`` in mm."""
    from pymeshpose.eval.vsd import vsd as vsd_error

    for g, rows in zip(groups, kept):
        img, obj = gt_images[(g.scene_id, g.im_id)], objs[g.obj_id]
        depth = img.depth
        g.errors["vsd"] = np.array(
            [
                [
                    vsd_error(
                        np.asarray(estimates[k]["R"], np.float64),
                        np.asarray(estimates[k]["t"], np.float64),
                        img.instances[gt].R,
                        img.instances[gt].t,
                        depth,
                        img.K,
                        obj.points,
                        obj.faces,
                        obj.diameter,
                        delta=delta,
                        taus=VSD_TAUS,
                    )
                    for gt in g.gt_ids
                ]
                for k in rows
            ],
            np.float64,
        ).reshape(len(rows), len(g.gt_ids), len(VSD_TAUS))


def _add_scaled_errors(groups: Sequence[_Group], objs: Mapping[int, ScoreObject], scale: float) -> None:
    """Adds the errors the thresholds apply to: MSSD and ADD(-S) / diameter, MSPD x ``scale`` (640 / width)."""
    for g in groups:
        d = objs[g.obj_id].diameter
        g.errors["mssd_norm"] = g.errors["mssd"] / d
        g.errors["mspd_scaled"] = g.errors["mspd"] * scale
        g.errors["add_s_norm"] = g.errors["add_s"] / d


def _threshold_setups(use_vsd: bool) -> dict[str, list[tuple[str, float]]]:
    """Per recall, the (error name, threshold) pairs it is the mean over (VSD: each tau, then each threshold)."""
    setups = {
        "mssd": [("mssd_norm", th) for th in MSSD_THRESHOLDS],
        "mspd": [("mspd_scaled", th) for th in MSPD_THRESHOLDS_PX],
        "add_s": [("add_s_norm", ADD_S_THRESHOLD)],
        "proj": [("proj", PROJ_THRESHOLD_PX)],
    }
    if use_vsd:
        setups["vsd"] = [("vsd", th) for _ in VSD_TAUS for th in VSD_THRESHOLDS]
    return setups


def _recalls(
    groups: Sequence[_Group], setups: Mapping[str, list[tuple[str, float]]], n_valid: Mapping[int, int]
) -> dict[str, dict[Any, np.ndarray]]:
    """Per setup, the recall at each of its thresholds: pooled (``"all"``) and per object (keys of ``n_valid``).

    ``n_valid``: the number of valid instances of each object.
    """
    total = sum(n_valid.values())
    recalls: dict[str, dict[Any, np.ndarray]] = {}
    for name, setup in setups.items():
        tp = {o: np.zeros(len(setup), np.int64) for o in n_valid}
        for g in groups:
            if name == "vsd":  # one tau after another, each with every threshold
                counts = [
                    _matched_counts(g.errors["vsd"][:, :, k], g.valid, VSD_THRESHOLDS) for k in range(len(VSD_TAUS))
                ]
                tp[g.obj_id] += np.concatenate(counts)
            else:
                tp[g.obj_id] += _matched_counts(g.errors[setup[0][0]], g.valid, [th for _, th in setup])
        pooled = sum(tp.values()) / total if total else np.zeros(len(setup))
        recalls[name] = {
            "all": pooled,
            **{o: tp[o] / n_valid[o] if n_valid[o] else np.zeros(len(setup)) for o in n_valid},
        }
    return recalls


def _recall_summary(recalls: Mapping[str, Mapping[Any, np.ndarray]], which, use_vsd: bool) -> dict[str, Any]:
    """The ARs and the ADD(-S) and 2D projection recalls of ``which`` (an object id, or ``"all"``)."""
    ar = {n: float(np.mean(recalls[n][which])) for n in ("mssd", "mspd")}
    ar_vsd = float(np.mean(recalls["vsd"][which])) if use_vsd else None
    return {
        "ar": float(np.mean([ar_vsd, ar["mssd"], ar["mspd"]])) if use_vsd else None,
        "ar_vsd": ar_vsd,
        "ar_mssd": ar["mssd"],
        "ar_mspd": ar["mspd"],
        "ar_mssd_mspd": float(np.mean([ar["mssd"], ar["mspd"]])),
        "add_s_recall": float(recalls["add_s"][which][0]),
        "proj_recall": float(recalls["proj"][which][0]),
    }


def _pair_errors(obj: ScoreObject, pairs: Sequence[tuple]) -> dict[str, np.ndarray]:
    """MSSD, MSPD, ADD(-S) and 2D projection error of (estimate row, image, instance id) pairs: (P,) each."""
    from pymeshpose import metrics

    if not pairs:
        return {n: np.zeros(0) for n in ("mssd", "mspd", "add_s", "proj")}
    R_e = np.stack([np.asarray(r["R"], np.float64).reshape(3, 3) for r, _, _ in pairs])
    t_e = np.stack([np.asarray(r["t"], np.float64).reshape(3) for r, _, _ in pairs])
    R_g = np.stack([img.instances[g].R for _, img, g in pairs])
    t_g = np.stack([img.instances[g].t for _, img, g in pairs])
    Ks = np.stack([img.K for _, img, _ in pairs])
    apart = np.linalg.norm(t_e - t_g, axis=1) >= obj.diameter  # the bounding spheres do not overlap
    out = {
        "mssd": metrics.mssd(obj.points, R_g, t_g, R_e, t_e, symmetries=obj.symmetries),
        "mspd": metrics.mspd(obj.points, Ks, R_g, t_g, R_e, t_e, symmetries=obj.symmetries),
        "add_s": _add_s(obj.points, obj.symmetric, R_g, t_g, R_e, t_e),
        "proj": metrics.proj2d(obj.points, Ks, R_g, t_g, R_e, t_e),
    }
    out = {k: np.asarray(v, np.float64).reshape(-1) for k, v in out.items()}
    out["mssd"][apart] = np.inf
    out["add_s"][apart] = np.inf
    return out


def _add_s(points, symmetric: bool, R_g, t_g, R_e, t_e) -> np.ndarray:
    import torch

    from pymeshpose import metrics
    from pymeshpose.geometry import orthonormalize

    if not symmetric:
        return metrics.add(points, R_g, t_g, R_e, t_e)
    # ADI needs rotations; a CSV's R is rounded (BOP writes about 7 digits): project it onto SO(3)
    return metrics.adi(points, R_g, t_g, orthonormalize(torch.from_numpy(np.ascontiguousarray(R_e))).numpy(), t_e)


def scores_table(scores: Mapping[str, Any], names: Mapping[int, str] | None = None) -> str:
    """A markdown table of :func:`score_estimates`' result: one row per object and one for all."""

    def pct(x) -> str:
        return "-" if x is None else f"{100 * x:.1f}"

    ar_name = "AR" if scores["ar"] is not None else "AR (MSSD, MSPD)"
    lines = [
        f"BOP19 scores: {scores['dataset']} {scores['split']}, {scores['targets']} targets, "
        f"{scores['scored']} of {scores['estimates']} estimates scored; VSD {scores['vsd']}.",
        "",
        f"| object | targets | {ar_name} | AR_VSD | AR_MSSD | AR_MSPD | ADD(-S) < 0.1d | 2D proj < 5 px |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rows = [(str(names.get(o, o)) if names else str(o), s) for o, s in scores["per_object"].items()]
    rows.append(("**all**", {**scores, "targets": scores["targets"]}))
    for name, s in rows:
        ar = s["ar"] if s["ar"] is not None else s["ar_mssd_mspd"]
        lines.append(
            f"| {name} | {s['targets']} | {pct(ar)} | {pct(s['ar_vsd'])} | {pct(s['ar_mssd'])} | "
            f"{pct(s['ar_mspd'])} | {pct(s['add_s_recall'])} | {pct(s['proj_recall'])} |"
        )
    lines.append("")
    lines.append(
        "Recalls in %, over the valid ground-truth instances (a missed target is a failure); the "
        "thresholds and the matching are the BOP toolkit's (eval_bop19_pose.py)."
    )
    return "\n".join(lines) + "\n"
