"""``pymeshpose track``: 6D poses through a video, the detector only where the track is lost.

    pymeshpose track --checkpoint lmo --video clip.mp4 --camera camera.json --out track/
    pymeshpose track --checkpoint runs/lmo-9/best.pt --detector runs/det/detector.pt \\
        --video frames/ --camera camera.json --out track/ --obj 9

``--video`` is a video file or a folder of images (the frames, in the order of their sorted names).
Writes into ``--out``:

* ``poses.jsonl``: one JSON object per frame, written as the frame is done (an interrupted run
  keeps every line written so far): frame, detected (whether the detector ran), lost (the objects
  whose track was lost), time_s, and poses (obj_id, R row-major, t mm, score, box, centroid,
  residual_mm, reconstruction_score, detection_score, source: "track" or "detector");
* ``overlay.mp4``: the frames with each pose's model outline (blue: tracked, orange: detected),
  unless ``--no-video``;
* ``summary.json``: frames, frames with a detection, poses per object, and the frame rate of the
  tracking itself (reading and drawing excluded).

The camera file is a BOP ``camera.json`` (its width and height must be the frames'), or a JSON
object with ``cam_K`` (9 numbers), whose principal point must lie in the frames.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pymeshpose track",
        description="Track the 6D poses of known objects through a video or a folder of frames: the detector "
        "runs on the first frame and where a track is lost, otherwise the ROI comes from the last pose.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--checkpoint",
        nargs="+",
        required=True,
        metavar="CKPT",
        help="trained checkpoint(s) or release files, one per object, or a shipped model set (lmo)",
    )
    p.add_argument("--video", required=True, metavar="PATH", help="video file, or a folder of frame images")
    p.add_argument(
        "--camera",
        required=True,
        metavar="CAMERA.json",
        help="BOP camera file (fx, fy, cx, cy, width, height) or a JSON object with 'cam_K'",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--detector", metavar="FILE", help="a trained detector, if the checkpoints hold none")
    p.add_argument("--models-dir", metavar="DIR", help="BOP models folder of the objects (default: the checkpoints')")
    p.add_argument("--obj", type=int, nargs="+", metavar="ID", help="objects to track (default: all)")
    p.add_argument(
        "--min-score",
        type=float,
        default=0.0,
        help="smallest reconstruction score that keeps a track (below it the detector runs; 0: no floor)",
    )
    p.add_argument(
        "--min-relative-score",
        type=float,
        default=0.25,
        help="smallest reconstruction score that keeps a track, as a fraction of the track's best so far; "
        "and that starts one, as a fraction of the object's best earlier track",
    )
    p.add_argument(
        "--min-mask", type=float, default=0.02, help="smallest share of the ROI the predicted mask must cover"
    )
    p.add_argument(
        "--max-scale-change",
        type=float,
        default=1.5,
        help="largest change of an object's projected size from one frame to the next in a track",
    )
    p.add_argument(
        "--redetect-every",
        type=int,
        default=0,
        metavar="N",
        help="also run the detector every N frames (0: only where a track is lost)",
    )
    p.add_argument(
        "--detection-candidates",
        type=int,
        default=3,
        metavar="N",
        help="run the networks on each object's N best detections and keep the best-scoring pose",
    )
    p.add_argument("--max-frames", type=int, metavar="N", help="stop after N frames")
    p.add_argument("--fps", type=float, help="frame rate of overlay.mp4 (default: the video's, else 30)")
    p.add_argument("--no-video", action="store_true", help="do not write overlay.mp4")
    p.add_argument("--threads", type=int, metavar="N", help="torch and native-core threads")
    return p


def _fail(message: str) -> int:
    print(f"pymeshpose track: error: {message}", file=sys.stderr)
    return 2


def check_camera_fits(K, size, height: int, width: int, path) -> None:
    """ValueError naming the camera file when it does not describe frames of height x width."""
    if size is not None and tuple(size) != (height, width):
        raise ValueError(f"--camera: {path} is for {size[1]}x{size[0]} images, the frames are {width}x{height}")
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (0.0 <= cx <= width and 0.0 <= cy <= height):
        raise ValueError(
            f"--camera: {path}: its principal point ({cx:g}, {cy:g}) is outside the {width}x{height} frames"
        )


class _Lines:
    """poses.jsonl: each line written whole with one write() on an O_APPEND descriptor, then flushed
    to the OS, so a killed run leaves complete lines."""

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o666)

    def write(self, record: dict) -> None:
        os.write(self._fd, (json.dumps(record, allow_nan=False) + "\n").encode("utf-8"))

    def close(self) -> None:
        os.close(self._fd)


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    import numpy as np

    import pymeshpose
    from pymeshpose.cli.predict import read_camera_file
    from pymeshpose.data.video import open_frames
    from pymeshpose.train.checkpoint import CheckpointError

    if args.max_frames is not None and args.max_frames < 1:
        return _fail(f"--max-frames: expected an integer >= 1, got {args.max_frames}")
    if args.fps is not None and not args.fps > 0:
        return _fail(f"--fps: expected a frame rate > 0, got {args.fps}")
    try:
        if args.threads is not None:
            pymeshpose.set_num_threads(args.threads)
        try:
            source = open_frames(args.video)
        except (FileNotFoundError, ValueError) as e:
            return _fail(f"--video: {e}")
        K, size = read_camera_file(args.camera)
        check_camera_fits(K, size, source.height, source.width, args.camera)
        estimator = pymeshpose.PoseEstimator.load(args.checkpoint, models_dir=args.models_dir, detector=args.detector)
        if not estimator.obj_ids:
            return _fail(f"--checkpoint: no pose network in {' '.join(args.checkpoint)} (a detector only)")
        if estimator.detector is None:
            return _fail("--detector: the checkpoints hold no detector, and tracking needs one to start")
        last: dict = {}

        def feed():
            for k, image in enumerate(source):
                if args.max_frames is not None and k >= args.max_frames:
                    return
                last["image"] = image
                yield image

        frames = estimator.track(
            feed(),
            K,
            obj_ids=args.obj,
            min_score=args.min_score,
            min_relative_score=args.min_relative_score,
            min_mask=args.min_mask,
            max_scale_change=args.max_scale_change,
            redetect_every=args.redetect_every,
            detection_candidates=args.detection_candidates,
        )
    except (CheckpointError, FileNotFoundError, ValueError, TypeError) as e:
        message = str(e).replace("obj_ids:", "--obj:")
        for name in (
            "min_score",
            "min_relative_score",
            "min_mask",
            "max_scale_change",
            "redetect_every",
            "detection_candidates",
        ):
            message = message.replace(f"{name}:", f"--{name.replace('_', '-')}:")
        return _fail(message)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = _Lines(out / "poses.jsonl")
    writer = None
    fps_out = args.fps or source.fps or 30.0
    summary = {
        "frames": 0,
        "detected_frames": 0,
        "lost": 0,
        "poses": {str(i): 0 for i in estimator.obj_ids},
        "track_seconds": 0.0,
    }
    started = time.perf_counter()
    try:
        for frame_result in frames:
            image = last["image"]
            lines.write(frame_result.to_dict())
            summary["frames"] += 1
            summary["detected_frames"] += int(frame_result.detected)
            summary["lost"] += len(frame_result.lost)
            summary["track_seconds"] += frame_result.seconds
            for p in frame_result.poses:
                summary["poses"][str(p.obj_id)] = summary["poses"].get(str(p.obj_id), 0) + 1
            if not args.no_video:
                if writer is None:
                    writer = _video_writer(out / "overlay.mp4", fps_out, source.width, source.height)
                writer.write(_overlay(image, frame_result, estimator, np.asarray(K)))
    except (ValueError, TypeError) as e:
        return _fail(str(e))
    except KeyboardInterrupt:
        print(
            f"pymeshpose track: interrupted after {summary['frames']} frames; {out / 'poses.jsonl'} holds them",
            file=sys.stderr,
        )
        return 130
    finally:
        lines.close()
        if writer is not None:
            writer.release()
    n = summary["frames"]
    summary["fps"] = n / summary["track_seconds"] if summary["track_seconds"] > 0 else None
    summary["wall_seconds"] = time.perf_counter() - started
    from pymeshpose._io import atomic_write_text

    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    fps = f"{summary['fps']:.1f}" if summary["fps"] else "n/a"
    print(f"tracked {n} frames ({summary['detected_frames']} with the detector), {fps} FPS; wrote {out}")
    return 0


def _video_writer(path: Path, fps: float, width: int, height: int):
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (int(width), int(height)))
    if not writer.isOpened():
        raise ValueError(f"--out: OpenCV cannot write an mp4 video to {path}; use --no-video")
    return writer


def _overlay(image, frame_result, estimator, K):
    """The frame (BGR, for VideoWriter) with each pose's model outline and a status line."""
    import cv2

    from pymeshpose.eval import viz

    drawn = image
    for p, src in zip(frame_result.poses, frame_result.sources):
        obj = estimator.object(p.obj_id)
        color = viz.BLUE if src == "track" else (255, 140, 0)
        drawn = viz.draw_pose_contours(drawn, obj.vertices, obj.faces, K, [(p.R, p.t, color)])
    text = f"frame {frame_result.index}  {1000 * frame_result.seconds:.1f} ms" + (
        "  detector" if frame_result.detected else ""
    )
    out = cv2.cvtColor(drawn, cv2.COLOR_RGB2BGR)
    cv2.putText(out, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
