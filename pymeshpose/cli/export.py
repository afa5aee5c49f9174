"""``pymeshpose export``: writes the compact release file of a trained network (for inference and
for shipping in ``pymeshpose/weights/<set>/``; :mod:`pymeshpose.models.release`).

    pymeshpose export --checkpoint runs/lmo-1/best.pt --out pymeshpose/weights/lmo/obj_000001.pt --no-mesh
    pymeshpose export --checkpoint runs/lmo-1/best.pt --out ape.pt --models-dir data/lmo/models --full-precision
    pymeshpose export --detector runs/det/detector.pt --out pymeshpose/weights/lmo/detector.pt

A pose network's release holds its weights (float16 unless --full-precision), the training config,
the mesh hierarchy and the object's model, so that ``PoseEstimator.load`` and ``pymeshpose predict``
need no dataset; no optimiser state, history or random state. With --no-mesh it holds no copy of the
model's vertices, faces or colours (only its diameter, symmetries and hash; the files shipped in the
repository must not copy the dataset's models): loaded alone, the network's output mesh stands in
for the model. Prints the file written and its size.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pymeshpose export",
        description="Write the compact, self-contained release file of a trained pose network or detector "
        "(weights in float16, the object's model and mesh hierarchy; no training state).",
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", metavar="CKPT", help="a pose network's training checkpoint (best.pt)")
    source.add_argument(
        "--detector",
        metavar="FILE",
        help="a detector file (pymeshpose train --detector's RUN_DIR/detector.pt) or its training checkpoint",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="the release file to write")
    p.add_argument(
        "--models-dir",
        metavar="DIR",
        help="BOP models folder of the object (default: the training dataset's, from the checkpoint)",
    )
    p.add_argument(
        "--full-precision",
        action="store_true",
        help="keep the weights in float32 (twice the size; predictions exactly the checkpoint's)",
    )
    p.add_argument(
        "--no-mesh",
        action="store_true",
        help="store no copy of the object's model (vertices, faces, colours), only its diameter, "
        "symmetries and hash, as for release files shipped in the repository; loaded without "
        "--models-dir, the network's own output mesh stands in for it (the distance then "
        "comes from that mesh's convex hull)",
    )
    return p


def _fail(message: str) -> int:
    print(f"pymeshpose export: error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    from pymeshpose.models.release import CheckpointError, export_detector_release, export_pose_release

    if args.detector is not None and args.models_dir is not None:
        return _fail("--models-dir: only with --checkpoint (a detector needs no object model)")
    if args.detector is not None and args.no_mesh:
        return _fail("--no-mesh: only with --checkpoint (a detector's release holds no object model)")
    half = not args.full_precision
    try:
        if args.checkpoint is not None:
            source = Path(args.checkpoint)
            out = export_pose_release(
                source, args.out, models_dir=args.models_dir, half=half, include_mesh=not args.no_mesh
            )
        else:
            source = Path(args.detector)
            out = export_detector_release(source, args.out, half=half)
    except (CheckpointError, FileNotFoundError, ValueError, TypeError, OSError) as e:
        return _fail(str(e))
    size, before = out.stat().st_size, source.stat().st_size
    mesh = ", no copy of the object's mesh" if args.no_mesh else ""
    print(
        f"wrote {out}: {size / 1e6:.2f} MB ({'float16' if half else 'float32'} weights{mesh}; {source} is "
        f"{before / 1e6:.2f} MB)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
