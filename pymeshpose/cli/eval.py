"""``pymeshpose eval``: evaluates trained checkpoints on a BOP dataset split.

    pymeshpose eval --checkpoint runs/lmo-1/best.pt --bop-root data --dataset lmo --out eval/lmo-1
    pymeshpose eval ... --gt-mask --gt-centroid          # the paper's Table 4 ablation
    pymeshpose eval ... --boxes detector --detector-threshold 0.1 --max-per-object 5 \
        --roi-shift 0.08 --roi-scales 0.9 1 1.15          # a wider search of each image
    pymeshpose eval --checkpoint lmo --bop-root data --dataset lmo --out eval/shipped   # the shipped models
    pymeshpose eval --detector runs/det/detector.pt --bop-root data --dataset lmo --out eval/det  # detector only

Writes into --out (see :mod:`pymeshpose.eval.report`): metrics.md / metrics.csv (per object:
ADD(-S) recall at 10% of the diameter, 2D projection recall at 5 px, AUC of ADD(-S) up to 100 mm,
mean rotation and translation errors), results.json, the BOP results CSV
``pymeshpose_<dataset>-<split>.csv`` (for the BOP toolkit), accuracy_curve.png, residual_hist.png
and pictures/ (the estimate in blue, the ground truth in green). With ROIs from the detector
(``--boxes detector``), or with a ``--detector`` and no ``--checkpoint``, also detector.md and
detector.json: the detector's recall and precision per object at IoU >= 0.5 against the same
targets (:func:`pymeshpose.train.detector.evaluate_detector`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pymeshpose.cli._search import add_search_arguments, flag_message, search_options


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pymeshpose eval",
        description="Evaluate checkpoints on a BOP split: per-object ADD(-S), 2D projection, AUC, rotation and "
        "translation errors, self-validation; tables, BOP results CSV and pictures in --out.",
    )
    p.add_argument(
        "--checkpoint",
        nargs="+",
        metavar="CKPT",
        help="checkpoint(s) or release files, one per object, or a shipped model set's name (e.g. lmo); "
        "without it, --detector alone is evaluated",
    )
    p.add_argument("--bop-root", required=True, metavar="ROOT", help="folder holding BOP datasets")
    p.add_argument("--dataset", required=True, metavar="NAME", help="BOP dataset name, e.g. lmo")
    p.add_argument("--split", default="test", help="split folder (default test)")
    p.add_argument(
        "--targets",
        default="bop19",
        metavar="bop19|all|FILE",
        help="bop19: the dataset's test_targets_bop19.json when present (default); all: every GT "
        "instance; or a targets file",
    )
    p.add_argument("--obj", type=int, nargs="+", metavar="ID", help="objects to evaluate (default: all checkpoints')")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--boxes",
        default="gt",
        metavar="gt|detector|FILE",
        help="ROIs from the ground-truth visible boxes (default), the detector (--detector, or the "
        "checkpoint's), or a BOP detections JSON file",
    )
    p.add_argument(
        "--detector",
        metavar="FILE",
        help="a trained detector (pymeshpose train --detector's RUN_DIR/detector.pt, a release, or a shipped "
        "set's name, e.g. lmo) for --boxes detector, or alone",
    )
    p.add_argument(
        "--gt-mask",
        action="store_true",
        help="ground-truth mask prior (mask_visib files; rendered from the GT poses when the split has none)",
    )
    p.add_argument("--gt-centroid", action="store_true", help="ground-truth centroid prior (projected model origin)")
    p.add_argument(
        "--models-dir",
        metavar="DIR",
        help="models folder (default: ROOT/NAME/models; also replaces the models release files hold, "
        "which must be the same meshes)",
    )
    p.add_argument("--pictures", type=int, default=6, metavar="N", help="pictures to draw (default 6, 0: none)")
    p.add_argument("--max-images", type=int, metavar="N", help="evaluate only the first N images")
    p.add_argument("--threads", type=int, metavar="N", help="torch and native-core threads")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    add_search_arguments(p)
    return p


def _fail(message: str) -> int:
    print(f"pymeshpose eval: error: {message}", file=sys.stderr)
    return 2


def evaluate_detector_files(
    detector,
    bop_root,
    dataset: str,
    out,
    *,
    split: str = "test",
    targets="bop19",
    max_images: int | None = None,
    names: dict | None = None,
) -> dict:
    """Evaluates a detector on a split's full images and writes ``detector.md`` and ``detector.json``
    into ``out``; the result of :func:`pymeshpose.train.detector.evaluate_detector`."""
    from pymeshpose._io import atomic_write_text
    from pymeshpose.eval import LMO_NAMES, detection_table
    from pymeshpose.train.detector import evaluate_detector

    if targets == "bop19" and not (Path(bop_root) / dataset / "test_targets_bop19.json").is_file():
        targets = None
    result = evaluate_detector(detector, bop_root, dataset, split, targets=targets, max_images=max_images)
    if names is None:
        names = LMO_NAMES if dataset in ("lm", "lmo") else {}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    which = {None: "every instance at least 10% visible", "bop19": "the BOP19 targets"}.get(
        result["targets"], result["targets"]
    )
    text = (
        f"# Detector: {dataset} {split}\n\n{result['images']} images; targets: {which}; a detection is "
        "correct at IoU >= 0.5 with a target's visible box (score >= 0.3).\n\n" + detection_table(result, names)
    )
    atomic_write_text(out / "detector.md", text)
    atomic_write_text(out / "detector.json", json.dumps(result, indent=1) + "\n")
    return result


def evaluate_checkpoints(
    estimator,
    bop_root,
    dataset: str,
    out,
    *,
    split: str = "test",
    targets="bop19",
    obj_ids=None,
    boxes="gt",
    gt_mask: bool = False,
    gt_centroid: bool = False,
    pictures: int = 6,
    max_images: int | None = None,
    progress: bool = True,
    title: str | None = None,
    notes: str = "",
    names: dict | None = None,
) -> dict:
    """Runs the estimator on a split and writes the whole evaluation folder (what the command does).

    ``names``: {obj_id: name} for the tables (default: LINEMOD's names on lm / lmo).

    Returns:
        {"evaluation": Evaluation, "run": EvalRun, "timing": dict, "files": {name: Path}}.
    """
    from pymeshpose.data.bop import save_bop_results
    from pymeshpose.eval import LMO_NAMES, PAPER_OCCLUSION_PROJ2D, EvalObject, evaluate_poses, write_report
    from pymeshpose.eval.report import LMO_REFERENCES
    from pymeshpose.eval.run import bop_results_rows, run_evaluation, timing_summary, write_pictures

    out = Path(out)
    run = run_evaluation(
        estimator,
        bop_root,
        dataset,
        split,
        targets=targets,
        obj_ids=obj_ids,
        boxes=boxes,
        gt_mask=gt_mask,
        gt_centroid=gt_centroid,
        progress=progress,
        max_images=max_images,
    )
    if names is None:
        names = LMO_NAMES if dataset in ("lm", "lmo") else {}
    objects = {
        o: EvalObject.from_model(_scoring_model(estimator, bop_root, dataset, o), names.get(o, ""))
        for o in {g["obj_id"] for g in run.ground_truth}
    }
    evaluation = evaluate_poses(run.predictions, run.ground_truth, objects)
    timing = timing_summary(run)
    priors = [n for n, on in (("GT mask", gt_mask), ("GT centroid", gt_centroid)) if on]
    box_text = {"gt": "ground-truth visible boxes", "detector": "the checkpoint's detector"}.get(
        str(boxes), f"detections {boxes}"
    )
    if boxes == "detector":
        per_object = "" if estimator.max_per_object is None else f", at most {estimator.max_per_object} per object"
        box_text += f" (score >= {estimator.detector_threshold:g}{per_object})"
    if boxes != "gt":
        framings = estimator.framings_per_detection
        box_text += f", {framings} ROI framing{'s' if framings > 1 else ''} per detection"
    box_text += f", pose score: {estimator.score}"
    text = (f"{notes}\n\n" if notes else "") + (
        f"Dataset `{dataset}`, split `{split}`, {timing['images']} images, ROIs from {box_text}"
        + (f", priors: {', '.join(priors)}" if priors else "")
        + ". "
        f"Estimation time: {1000 * timing['mean_image_s']:.1f} ms per image; per estimate "
        + ", ".join(f"{k} {1e3 * v:.2f} ms" for k, v in timing["per_estimate_s"].items() if v > 0)
        + "."
    )
    paper = PAPER_OCCLUSION_PROJ2D if dataset == "lmo" else None
    files = write_report(
        evaluation,
        out,
        title=title or f"pymeshpose evaluation: {dataset} {split}",
        paper=paper,
        notes=text,
        references=LMO_REFERENCES if dataset == "lmo" else None,
    )
    bop_csv = out / f"pymeshpose_{dataset}-{split}.csv"
    rows = bop_results_rows(run)
    save_bop_results(bop_csv, rows)
    files["bop_csv"] = bop_csv
    scores = _bop19_scores(rows, run, bop_root, dataset, split, targets, names)
    if scores is not None:
        from pymeshpose._io import atomic_write_text
        from pymeshpose.eval.bop19 import scores_table

        files["bop19_json"], files["bop19_md"] = out / "scores_bop19.json", out / "scores_bop19.md"
        atomic_write_text(files["bop19_json"], json.dumps(scores, indent=1) + "\n")
        atomic_write_text(files["bop19_md"], scores_table(scores, names))
    (out / "timing.json").write_text(json.dumps(timing, indent=1) + "\n")
    if pictures > 0:
        files["pictures"] = write_pictures(run, evaluation, estimator, out / "pictures", count=pictures)
    return {"evaluation": evaluation, "run": run, "timing": timing, "files": files, "bop19": scores}


def _scoring_model(estimator, bop_root, dataset: str, obj_id: int):
    """The model the metrics use: the dataset's models_eval (as the BOP toolkit scores), else the estimator's."""
    from pymeshpose.data.objects import ObjectModel

    folder = Path(bop_root) / dataset / "models_eval"
    if (folder / f"obj_{int(obj_id):06d}.ply").is_file():
        return ObjectModel.from_bop(folder, obj_id, repair=False)
    return estimator.object(obj_id)


def _bop19_scores(rows, run, bop_root, dataset: str, split: str, targets, names) -> dict | None:
    """BOP19 scores of the evaluation's own estimates (:func:`pymeshpose.eval.bop19.score_estimates`),
    over the targets of the evaluated objects and images; None without a targets file."""
    from pymeshpose.eval.bop19 import score_estimates

    path = Path(bop_root) / dataset / "test_targets_bop19.json" if targets == "bop19" else targets
    if path is None or not Path(path).is_file():
        return None
    images = sorted({(g["scene_id"], g["im_id"]) for g in run.ground_truth})
    obj_ids = sorted({g["obj_id"] for g in run.ground_truth})
    if not images:
        return None
    return score_estimates(rows, bop_root, dataset, split, path, obj_ids=obj_ids, images=images)


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    import pymeshpose
    from pymeshpose.eval import metrics_table
    from pymeshpose.train.checkpoint import CheckpointError

    root = Path(args.bop_root) / args.dataset
    if not root.is_dir():
        return _fail(f"--bop-root/--dataset: {root}: no such dataset folder")
    if not (root / args.split).is_dir():
        return _fail(f"--split: {root / args.split}: no such split folder")
    targets = {"bop19": "bop19", "all": None}.get(args.targets, args.targets)
    if targets not in ("bop19", None) and not Path(targets).is_file():
        return _fail(f"--targets: {targets}: no such file")
    boxes = args.boxes
    if boxes not in ("gt", "detector") and not Path(boxes).is_file():
        return _fail(f"--boxes: {boxes}: expected gt, detector or a detections file")
    if (args.gt_mask or args.gt_centroid) and boxes != "gt":
        return _fail("--gt-mask/--gt-centroid: need --boxes gt (one ROI per ground-truth target)")
    if not args.checkpoint and not args.detector:
        return _fail(
            "--checkpoint: give the pose networks to evaluate, or --detector FILE alone to evaluate a detector"
        )
    try:
        if args.threads is not None:
            pymeshpose.set_num_threads(args.threads)
        if not args.checkpoint:
            detector = pymeshpose.PoseEstimator.load([], detector=args.detector).detector
            result = evaluate_detector_files(
                detector,
                args.bop_root,
                args.dataset,
                args.out,
                split=args.split,
                targets=targets,
                max_images=args.max_images,
            )
            print((Path(args.out) / "detector.md").read_text(), end="")
            print(f"results in {args.out}")
            return 0
        estimator = pymeshpose.PoseEstimator.load(
            args.checkpoint,
            models_dir=args.models_dir or root / "models",
            detector=args.detector,
            **search_options(args),
        )
        if not estimator.obj_ids:
            return _fail(f"--checkpoint: no pose network to evaluate in {' '.join(args.checkpoint)} (a detector only)")
        if boxes == "detector" and estimator.detector is None:
            return _fail("--boxes detector: the checkpoints hold no detector; give --detector FILE")
        result = evaluate_checkpoints(
            estimator,
            args.bop_root,
            args.dataset,
            args.out,
            split=args.split,
            targets=targets,
            obj_ids=args.obj,
            boxes=boxes,
            gt_mask=args.gt_mask,
            gt_centroid=args.gt_centroid,
            pictures=args.pictures,
            max_images=args.max_images,
            progress=args.progress,
        )
    except (CheckpointError, FileNotFoundError, ValueError, TypeError) as e:
        return _fail(flag_message(str(e)))
    print(metrics_table(result["evaluation"]), end="")
    if result["bop19"] is not None:
        print((Path(args.out) / "scores_bop19.md").read_text(), end="")
    if boxes == "detector":
        try:
            evaluate_detector_files(
                estimator.detector,
                args.bop_root,
                args.dataset,
                args.out,
                split=args.split,
                targets=targets,
                max_images=args.max_images,
            )
        except (FileNotFoundError, ValueError) as e:
            return _fail(str(e))
        print((Path(args.out) / "detector.md").read_text(), end="")
    print(f"results in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
