"""``pymeshpose predict``: 6D poses in one image, printed as JSON.

    pymeshpose predict --checkpoint runs/lmo-1/best.pt --image scene/rgb/000003.png --camera lmo/camera.json \\
        --box 1 300 180 360 250
    pymeshpose predict --checkpoint a.pt b.pt --image im.png --camera camera.json --detections dets.json
    pymeshpose predict --checkpoint lmo --image im.png --camera camera.json   # the shipped LM-O models

Output (stdout): a JSON list, one entry per pose: obj_id, R (9 numbers, row-major), t (mm), score,
box, centroid (pixels), residual_mm, reconstruction_score, detection_score, silhouette_iou; plus
``time_s`` per image.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pymeshpose.cli._search import add_search_arguments, flag_message, search_options


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pymeshpose predict",
        description="Estimate the 6D poses (R, t in mm, camera frame) of known objects in one RGB image. "
        "Boxes come from --box / --detections, or from the checkpoint's detector.",
    )
    p.add_argument(
        "--checkpoint",
        nargs="+",
        required=True,
        metavar="CKPT",
        help="trained checkpoint(s) (pymeshpose train's best.pt) or release files (pymeshpose export), one per "
        "object, or the name of a model set shipped in the package (e.g. lmo)",
    )
    p.add_argument("--image", required=True, metavar="PATH", help="RGB image (PNG/JPEG)")
    p.add_argument(
        "--camera",
        required=True,
        metavar="CAMERA.json",
        help="BOP camera file (fx, fy, cx, cy), or a JSON object with 'cam_K' (9 numbers, row-major)",
    )
    p.add_argument(
        "--box",
        nargs=5,
        action="append",
        type=float,
        metavar=("OBJ", "X0", "Y0", "X1", "Y1"),
        help="a detection: object id and box corners in pixels (repeatable)",
    )
    p.add_argument(
        "--detections",
        metavar="FILE",
        help="JSON list of detections: {obj_id|category_id, box [x0, y0, x1, y1] | bbox [x, y, w, h], score}",
    )
    p.add_argument(
        "--models-dir",
        metavar="DIR",
        help="BOP models folder of the objects (default: the training dataset's, from the checkpoint; release "
        "files hold their objects' models)",
    )
    p.add_argument(
        "--detector",
        metavar="FILE",
        help="a trained detector (pymeshpose train --detector's RUN_DIR/detector.pt), used when no "
        "--box / --detections is given",
    )
    p.add_argument("--out-image", metavar="PNG", help="also write the image with the estimated contours (blue)")
    p.add_argument("--threads", type=int, metavar="N", help="torch and native-core threads")
    add_search_arguments(p)
    return p


def _fail(message: str) -> int:
    print(f"pymeshpose predict: error: {message}", file=sys.stderr)
    return 2


def read_camera(path) -> "object":
    """K (3, 3) from a BOP camera.json or a JSON object with cam_K; raises ValueError naming the file."""
    return read_camera_file(path)[0]


def read_camera_file(path) -> tuple:
    """(K (3, 3), (height, width) or None) from a BOP camera.json (which gives the image size) or a
    JSON object with cam_K (which does not), read once; errors name the file."""
    import numpy as np

    from pymeshpose.data.bop import load_json
    from pymeshpose.data.bop.files import camera_from_json

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--camera: {path}: no such file")
    content = load_json(path)
    if isinstance(content, dict) and "cam_K" in content:
        K = np.asarray(content["cam_K"], dtype=np.float64)
        if K.size != 9:
            raise ValueError(f"--camera: {path}: 'cam_K' expected 9 numbers, got {K.size}")
        return K.reshape(3, 3), None
    cam = camera_from_json(content, path)
    return cam["K"], (int(cam["height"]), int(cam["width"]))


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    import numpy as np

    import pymeshpose
    from pymeshpose.data.bop import load_image, load_json
    from pymeshpose.train.checkpoint import CheckpointError

    try:
        if args.threads is not None:
            pymeshpose.set_num_threads(args.threads)
        image_path = Path(args.image)
        if not image_path.is_file():
            return _fail(f"--image: {image_path}: no such file")
        image = load_image(image_path)
        K = read_camera(args.camera)
        detections = None
        if args.box:
            detections = [{"obj_id": int(b[0]), "box": b[1:]} for b in args.box]
        if args.detections:
            path = Path(args.detections)
            if not path.is_file():
                return _fail(f"--detections: {path}: no such file")
            extra = load_json(path)
            if not isinstance(extra, list):
                return _fail(f"--detections: {path}: expected a JSON list of detections")
            detections = (detections or []) + extra
        estimator = pymeshpose.PoseEstimator.load(
            args.checkpoint, models_dir=args.models_dir, detector=args.detector, **search_options(args)
        )
        if not estimator.obj_ids:
            return _fail(f"--checkpoint: no pose network in {' '.join(args.checkpoint)} (a detector only)")
        if detections is None and estimator.detector is None:
            return _fail(
                "no detections: the checkpoint has no detector; give --box OBJ X0 Y0 X1 Y1, --detections FILE "
                "or --detector FILE"
            )
        poses = estimator.predict(image, K, detections)
    except (CheckpointError, FileNotFoundError, ValueError, TypeError) as e:
        return _fail(flag_message(str(e)))
    timing = estimator.last_timings.get("total", float("nan"))
    out = [dict(p.to_dict(), time_s=timing) for p in poses]
    # one pose per line: readable, and still one JSON list
    print("[" + ",\n ".join(json.dumps(p) for p in out) + "]")
    if args.out_image:
        from pymeshpose.eval import viz

        drawn = image
        for p in poses:
            obj = estimator.object(p.obj_id)
            drawn = viz.draw_pose_contours(drawn, obj.vertices, obj.faces, np.asarray(K), [(p.R, p.t, viz.BLUE)])
        viz.save_png(args.out_image, drawn)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
