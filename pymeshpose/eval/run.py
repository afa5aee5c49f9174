"""Running a :class:`pymeshpose.PoseEstimator` over a BOP split, and the report's pictures.

:func:`run_evaluation` is what ``pymeshpose eval`` does before :func:`pymeshpose.eval.evaluate_poses`:
it runs the estimator on every image holding a target instance and collects the predictions, the
ground truth and the per-image times (the BOP results' ``time`` column).

Boxes (where the ROIs come from):

* ``"gt"`` (default): per target instance, the ROI the training crops use,
  :func:`pymeshpose.data.crops.square_roi` of its ground-truth visible box (``bbox_visib``), so the
  network and the lifting are evaluated without a detector's errors (one estimate per target);
* ``"detector"``: the estimator's detector on the full image;
* a path to a BOP detections file (JSON list of {scene_id, image_id, category_id, bbox [x, y, w, h],
  score}, e.g. BOP's default detections).

Ground-truth priors (paper Table 4): ``gt_mask`` feeds the instance's visible mask (the split's
mask_visib files; splits without them, such as the real LM-O test images here, get the masks
rendered from the ground-truth poses of every annotated instance of the image with
:func:`pymeshpose.render.render_masks`, so occlusion by unannotated objects is ignored);
``gt_centroid`` feeds the projected ground-truth model origin, ``K t / t_z``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from pymeshpose.eval import viz
from pymeshpose.eval.evaluate import Evaluation

__all__ = ["EvalRun", "load_detections", "run_evaluation", "write_pictures"]


@dataclass
class EvalRun:
    """What :func:`run_evaluation` collected.

    Attributes:
        predictions: dicts for :func:`pymeshpose.eval.evaluate_poses` and the BOP CSV: scene_id,
            im_id, obj_id, R, t, score, residual (mm), time (s, the image's total estimation time).
        ground_truth: the target instances: scene_id, im_id, obj_id, inst_id, R, t, K.
        poses: {(scene_id, im_id, obj_id, inst_id): Pose} for up to ``keep_poses`` target instances
            (GT boxes: the estimate of that instance), for pictures.
        image_times: seconds per image (estimator only, no file reading).
        stage_times: summed seconds per stage (detect, crop, network, centroid, lift, output).
        dataset: the BopDataset evaluated.
    """

    predictions: list[dict]
    ground_truth: list[dict]
    poses: dict = field(default_factory=dict)
    image_times: list[float] = field(default_factory=list)
    stage_times: dict = field(default_factory=dict)
    dataset: object = None


def load_detections(path) -> dict[tuple[int, int], list[dict]]:
    """Reads a BOP detections JSON file: {(scene_id, im_id): [{"obj_id", "bbox", "score"}, ...]}.

    Raises:
        FileNotFoundError: no such file. ValueError: not a list of detection dicts (names the entry).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: detections file not found")
    try:
        entries = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e})") from None
    if not isinstance(entries, list):
        raise ValueError(f"{path}: expected a JSON list of detections, got {type(entries).__name__}")
    out: dict[tuple[int, int], list[dict]] = {}
    for k, d in enumerate(entries):
        try:
            key = (int(d["scene_id"]), int(d.get("image_id", d.get("im_id"))))
            out.setdefault(key, []).append(
                {
                    "obj_id": int(d.get("category_id", d.get("obj_id"))),
                    "bbox": [float(x) for x in d["bbox"]],
                    "score": float(d.get("score", 1.0)),
                }
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(
                f"{path}: detection {k}: expected scene_id, image_id, category_id, bbox, score ({e})"
            ) from None
    return out


def _visible_masks(bop_image, objects: dict, height: int, width: int) -> np.ndarray:
    from pymeshpose.render import RenderObject, render_masks

    objs = [RenderObject(objects[i.obj_id].vertices, objects[i.obj_id].faces, i.R, i.t) for i in bop_image.instances]
    return render_masks(objs, bop_image.K, height, width).visible


def run_evaluation(
    estimator,
    bop_root,
    dataset: str,
    split: str = "test",
    *,
    targets="bop19",
    obj_ids=None,
    boxes="gt",
    gt_mask: bool = False,
    gt_centroid: bool = False,
    keep_poses: int = 200,
    progress: bool = True,
    max_images: int | None = None,
) -> EvalRun:
    """Runs the estimator over the target instances of a BOP split (module docstring).

    Args:
        estimator: a :class:`pymeshpose.PoseEstimator`.
        bop_root, dataset, split: the BOP split.
        targets: "bop19" (the dataset's test_targets_bop19.json, when it exists; else every GT
            instance), None (every GT instance) or a targets file.
        obj_ids: objects to evaluate (default: those the estimator has networks for).
        boxes: "gt", "detector" or a detections file (module docstring).
        gt_mask, gt_centroid: ground-truth priors (module docstring; GT boxes only).
        keep_poses: how many target instances keep their full :class:`~pymeshpose.Pose` (pictures).
        progress: show a progress bar.
        max_images: evaluate only the first this many images (quick checks).

    Raises:
        FileNotFoundError: a missing split, targets or detections file. ValueError: bad arguments.
    """
    from tqdm.auto import tqdm

    from pymeshpose.data.bop import BopDataset
    from pymeshpose.data.crops import square_roi
    from pymeshpose.data.objects import ObjectModel

    if boxes not in ("gt", "detector") and not isinstance(boxes, (str, Path)):
        raise ValueError(f"boxes: expected 'gt', 'detector' or a detections file, got {boxes!r}")
    if (gt_mask or gt_centroid) and boxes != "gt":
        raise ValueError("gt_mask, gt_centroid: the ground-truth priors need boxes='gt' (one ROI per target)")
    wanted = list(estimator.obj_ids) if obj_ids is None else [int(o) for o in obj_ids]
    unknown = [o for o in wanted if o not in estimator.obj_ids]
    if unknown:
        raise ValueError(f"obj_ids: the estimator has no network for {unknown} (it has {list(estimator.obj_ids)})")
    root = Path(bop_root) / dataset
    if targets == "bop19" and not (root / "test_targets_bop19.json").is_file():
        targets = None
    ds = BopDataset(bop_root, dataset, split, targets=targets, obj_ids=wanted)
    detections = None if boxes in ("gt", "detector") else load_detections(boxes)
    objects = {o: estimator.object(o) for o in wanted}
    cache = dict(objects)

    def models(obj_id: int):
        """Object models of every annotated instance (the evaluated ones are the estimator's)."""
        if obj_id not in cache:
            cache[obj_id] = ObjectModel.from_bop(ds.models_dir, obj_id)
        return cache[obj_id]

    run = EvalRun(predictions=[], ground_truth=[], dataset=ds, stage_times=dict.fromkeys(_STAGES, 0.0))
    keys = ds.image_keys if max_images is None else ds.image_keys[:max_images]
    for scene_id, im_id in tqdm(keys, desc="evaluating", unit="image", disable=not progress):
        img = ds.image(scene_id, im_id)
        chosen = [img.instances[i] for i in img.target_inst_ids]
        for inst in chosen:
            run.ground_truth.append(
                {
                    "scene_id": scene_id,
                    "im_id": im_id,
                    "obj_id": inst.obj_id,
                    "inst_id": inst.inst_id,
                    "R": inst.R,
                    "t": inst.t,
                    "K": img.K,
                }
            )
        image = img.image
        h, w = image.shape[:2]
        results: list[tuple[object, object]] = []  # (pose, instance or None)
        elapsed = 0.0
        if boxes == "gt":
            masks = None
            if gt_mask and any(i.mask_visib_path is None for i in chosen):
                masks = _visible_masks(img, {i.obj_id: models(i.obj_id) for i in img.instances}, h, w)
            for obj_id in sorted({i.obj_id for i in chosen}):
                insts = [i for i in chosen if i.obj_id == obj_id]
                rois = np.stack([square_roi(_visible_box(i, img, models), estimator.roi_pad(obj_id)) for i in insts])
                kw = {}
                if gt_mask:
                    kw["gt_masks"] = np.stack([masks[i.inst_id] if masks is not None else i.mask_visib for i in insts])
                if gt_centroid:
                    kw["gt_centroids"] = np.stack([(img.K @ i.t)[:2] / (img.K @ i.t)[2] for i in insts])
                t0 = time.perf_counter()
                poses = estimator.estimate(image, img.K, obj_id, rois=rois, **kw)
                elapsed += time.perf_counter() - t0
                _add_stages(run.stage_times, estimator.last_timings)
                results += list(zip(poses, insts))
        else:
            dets = None if detections is None else detections.get((scene_id, im_id), [])
            t0 = time.perf_counter()
            poses = estimator.predict(image, img.K, dets)
            elapsed += time.perf_counter() - t0
            _add_stages(run.stage_times, estimator.last_timings)
            results += [(p, None) for p in poses if p.obj_id in objects]
        run.image_times.append(elapsed)
        for pose, inst in results:
            run.predictions.append(
                {
                    "scene_id": scene_id,
                    "im_id": im_id,
                    "obj_id": pose.obj_id,
                    "R": pose.R,
                    "t": pose.t,
                    "score": pose.score,
                    "residual": pose.residual,
                    "time": elapsed,
                }
            )
            if inst is not None and len(run.poses) < keep_poses:
                run.poses[(scene_id, im_id, inst.obj_id, inst.inst_id)] = pose
        if boxes != "gt" and len(run.poses) < keep_poses:
            # detections: keep each target's best-scoring estimate of its object, for pictures
            for inst in chosen:
                cands = [p for p, _ in results if p.obj_id == inst.obj_id]
                if cands and len(run.poses) < keep_poses:
                    run.poses[(scene_id, im_id, inst.obj_id, inst.inst_id)] = max(cands, key=lambda p: p.score)
    return run


#: the stages of PoseEstimator.last_timings
_STAGES = ("detect", "crop", "network", "centroid", "lift", "output")


def _add_stages(total: dict, last: dict) -> None:
    for k in _STAGES:
        total[k] = total.get(k, 0.0) + float(last.get(k, 0.0))


def _visible_box(inst, img, models) -> np.ndarray:
    """The instance's BOP bbox_visib; rendered from the GT poses when the split has no scene_gt_info."""
    if inst.bbox_visib is not None:
        if inst.bbox_visib[2] < 0:
            raise ValueError(
                f"scene {inst.scene_id}, image {inst.im_id}, instance {inst.inst_id}: the object is not "
                "visible (bbox_visib -1); it cannot be a target"
            )
        return inst.bbox_visib
    from pymeshpose.render import RenderObject, render_masks

    h, w = img.image.shape[:2]
    objs = [RenderObject(models(i.obj_id).vertices, models(i.obj_id).faces, i.R, i.t) for i in img.instances]
    return render_masks(objs, img.K, h, w).bbox_visib[inst.inst_id]


def _choose(evaluation: Evaluation, keys: Sequence[tuple], count: int) -> list[tuple[str, dict]]:
    """Up to ``count`` instances among ``keys``: the best, median and worst by ADD(-S)/diameter, then spread."""
    rows = {(r["scene_id"], r["im_id"], r["obj_id"], r["inst_id"]): r for r in evaluation.instances}
    avail = [rows[k] for k in keys if k in rows and rows[k]["found"]]
    if not avail or count <= 0:
        return []
    rel = np.array([r["add_mm"] / evaluation.per_object[r["obj_id"]]["diameter"] for r in avail])
    order = np.argsort(rel, kind="stable")
    picks = np.unique(np.round(np.linspace(0, len(order) - 1, min(count, len(order)))).astype(int))
    out = []
    for rank, p in enumerate(picks):
        label = "best" if rank == 0 else "worst" if p == len(order) - 1 else f"rank {p + 1}/{len(order)}"
        out.append((label, avail[order[p]]))
    return out


def write_pictures(run: EvalRun, evaluation: Evaluation, estimator, folder, count: int = 6) -> list[Path]:
    """PNG figures of ``count`` target instances (best to worst ADD(-S)), like the paper's Fig. 3.

    Each figure: (a) the image zoomed on the object with the ground-truth (green) and estimated
    (blue) silhouette contours, (b) the ROI with the predicted mask and centroid heatmap (blue
    cross: decoded centroid, green cross: ground truth), (c) the reconstructed mesh and (d) the
    ground-truth mesh, both in the allocentric frame (as the ROI's virtual camera sees them).

    Returns:
        The files written (``folder/pose_XX_<scene>_<im>_obj<id>.png``).
    """
    import torch

    from pymeshpose.geometry import ego_to_allo

    folder = Path(folder)
    paths = []
    for k, (label, row) in enumerate(_choose(evaluation, list(run.poses), count)):
        key = (row["scene_id"], row["im_id"], row["obj_id"], row["inst_id"])
        pose = run.poses[key]
        gt = next(g for g in run.ground_truth if (g["scene_id"], g["im_id"], g["obj_id"], g["inst_id"]) == key)
        obj = estimator.object(row["obj_id"])
        img = run.dataset.image(row["scene_id"], row["im_id"])
        image = img.image
        drawn = viz.draw_pose_contours(
            image, obj.vertices, obj.faces, img.K, [(gt["R"], gt["t"], viz.GREEN), (pose.R, pose.t, viz.BLUE)]
        )
        x0, y0, x1, y1 = pose.roi
        side = 1.3 * (x1 - x0)
        cu, cv = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        a = viz.zoom(drawn, (cu - side / 2, cv - side / 2, cu + side / 2, cv + side / 2), 256)
        S = pose.mask.shape[0]
        A = _roi_matrix(pose.roi, S)
        p = A @ (img.K @ gt["t"])
        b = viz.overlay_localization(
            pose.roi_image, pose.mask, pose.heatmap, _to_roi(A, pose.centroid), p[:2] / p[2], scale=max(1, 256 // S)
        )
        faces = estimator.mesh_faces(row["obj_id"])
        radius = 0.55 * obj.diameter
        c = viz.render_mesh(pose.mesh, faces, size=256, radius=radius)
        R_a = ego_to_allo(torch.from_numpy(gt["R"]), torch.from_numpy(gt["t"])).numpy()
        canonical = estimator.mesh_vertices(row["obj_id"])
        d = viz.render_mesh(canonical @ R_a.T, faces, size=256, radius=radius)
        caption = (
            f"{label}: ADD(-S) {row['add_mm']:.1f} mm, 2D {row['proj_px']:.1f} px, rot {row['rot_deg']:.1f} deg,"
            f" score {pose.score:.3g}"
        )
        figure = viz.tile(
            [a, b, c, d],
            height=256,
            labels=[
                "(a) GT green / estimate blue",
                "(b) mask + centroid",
                "(c) reconstructed mesh",
                "(d) ground-truth mesh",
            ],
        )
        figure = _caption(figure, caption)
        name = f"pose_{k:02d}_{row['scene_id']:06d}_{row['im_id']:06d}_obj{row['obj_id']:02d}.png"
        paths.append(viz.save_png(folder / name, figure))
    return paths


def _roi_matrix(roi, size: int) -> np.ndarray:
    from pymeshpose.data.crops import roi_matrix

    return roi_matrix(roi, size)


def _to_roi(A: np.ndarray, uv) -> np.ndarray:
    p = A @ np.array([uv[0], uv[1], 1.0])
    return p[:2] / p[2]


def _caption(image: np.ndarray, text: str) -> np.ndarray:
    import cv2

    band = np.full((26, image.shape[1], 3), 255, np.uint8)
    cv2.putText(band, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([image, band], axis=0)


def bop_results_rows(run: EvalRun) -> list[dict]:
    """The predictions as rows for :func:`pymeshpose.data.bop.save_bop_results`."""
    return [{k: p[k] for k in ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")} for p in run.predictions]


def timing_summary(run: EvalRun) -> dict:
    """Mean seconds per image and per estimate, and per stage per estimate."""
    n_img = max(1, len(run.image_times))
    n_est = max(1, len(run.predictions))
    return {
        "images": len(run.image_times),
        "estimates": len(run.predictions),
        "mean_image_s": float(np.sum(run.image_times) / n_img),
        "per_estimate_s": {k: float(v / n_est) for k, v in run.stage_times.items()},
        "total_s": float(np.sum(run.image_times)) if run.image_times else 0.0,
    }
