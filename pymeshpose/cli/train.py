"""``pymeshpose train``: trains the pose network for one object of a BOP dataset, or the detector.

    pymeshpose train --bop-root ROOT --dataset lmo --obj 1 --out runs/lmo-1
    pymeshpose train --out runs/lmo-1 --resume              # continue an interrupted run
    pymeshpose train --detector --bop-root ROOT --dataset lmo --out runs/det   # all objects of the split
    pymeshpose train --detector ... --widths 32 64 128 192 256 --head-channels 128   # a wider detector
    torchrun --nproc_per_node 4 -m pymeshpose.cli.main train ...   # data parallel, batch split over processes

Checkpoints and logs go to the run folder (see :mod:`pymeshpose.train.loop`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# flag -> TrainConfig field (the flags every command shares come first)
_FIELDS = {
    "bop_root": "bop_root",
    "dataset": "dataset",
    "obj": "obj_id",
    "split": "split",
    "val_split": "val_split",
    "val_fraction": "val_fraction",
    "epochs": "epochs",
    "batch_size": "batch_size",
    "lr": "lr",
    "seed": "seed",
    "device": "device",
    "workers": "workers",
    "roi_size": "roi_size",
    "checkpoint_every": "checkpoint_every",
    "val_every": "val_every",
    "mesh_vertices": "mesh_vertices",
    "mesh_levels": "mesh_levels",
    "augment": "augment",
    "progress": "progress",
    "lambda_m": "lambda_m",
    "lambda_p": "lambda_p",
    "lambda_r": "lambda_r",
    "pose_warmup": "pose_warmup",
    "teacher_forcing": "teacher_forcing",
    "lr_step": "lr_step",
    "lr_gamma": "lr_gamma",
    "grad_clip": "grad_clip",
    "augment_recipe": "augment_recipe",
    "mask": "mask",
    "roi_shift": "roi_shift",
    "roi_scale": "roi_scale",
    "widths": "widths",
    "head_channels": "head_channels",
}


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pymeshpose train",
        description="Train the pose network (localizer + GraphCNN mesh reconstruction + Procrustes) for one "
        "object of a BOP dataset; writes checkpoints (last.pt, best.pt) and logs to --out.",
        argument_default=argparse.SUPPRESS,
    )
    d = p.add_argument_group("data")
    d.add_argument("--bop-root", metavar="ROOT", help="folder holding BOP datasets (ROOT/NAME/...)")
    d.add_argument("--dataset", metavar="NAME", help="BOP dataset name, e.g. lmo (default lmo)")
    d.add_argument(
        "--obj",
        type=int,
        nargs="+",
        metavar="ID",
        help="BOP object id (default 1); with --detector one or several (default: every object of the split)",
    )
    d.add_argument("--split", help="training split folder (default train_synth)")
    d.add_argument(
        "--val-split",
        metavar="SPLIT",
        help="validation split folder (default: hold out --val-fraction of the training images)",
    )
    d.add_argument(
        "--val-fraction",
        type=float,
        metavar="F",
        help="fraction of the training images held out when no --val-split (default 0.1)",
    )
    t = p.add_argument_group("training")
    t.add_argument("--out", required=True, metavar="RUN_DIR", help="run folder for checkpoints and logs")
    t.add_argument(
        "--detector",
        action="store_true",
        default=False,
        help="train the 2D detector (full images, all --obj objects) instead of a pose network; "
        "RUN_DIR/detector.pt is then what PoseEstimator.load(detector=...) and --detector of "
        "eval / predict take",
    )
    t.add_argument(
        "--resume",
        action="store_true",
        default=False,
        help="continue the run in RUN_DIR from last.pt (its saved config is used; --epochs may extend it)",
    )
    t.add_argument("--epochs", type=int, help="epochs (default 75; detector 30)")
    t.add_argument("--batch-size", type=int, metavar="B", help="batch size over all processes (default 8)")
    t.add_argument("--lr", type=float, help="Adam learning rate (default 3e-4; detector 1e-3)")
    t.add_argument("--seed", type=int, help="random seed (default 0)")
    t.add_argument("--roi-size", type=int, metavar="S", help="ROI crop side in pixels (default 128)")
    t.add_argument(
        "--mesh-vertices",
        type=int,
        metavar="V",
        help="vertices of the reconstructed (finest) mesh level (default 1000)",
    )
    t.add_argument("--mesh-levels", type=int, metavar="L", help="mesh hierarchy levels (default 3)")
    t.add_argument(
        "--lr-step",
        type=int,
        metavar="E",
        help="multiply the learning rate by --lr-gamma every E epochs (default 25; 0: constant)",
    )
    t.add_argument("--lr-gamma", type=float, metavar="G", help="learning-rate factor of --lr-step (default 0.3)")
    t.add_argument("--grad-clip", type=float, metavar="N", help="clip the global gradient norm to N (default 0: off)")
    t.add_argument("--lambda-m", type=float, metavar="W", help="mask loss weight inside L_s (default 1000)")
    t.add_argument(
        "--lambda-p", type=float, metavar="W", help="rotation loss L_a weight (default 0.5; the paper's is 5)"
    )
    t.add_argument(
        "--lambda-r",
        type=float,
        metavar="W",
        help="weight of an auxiliary rotation head's loss L_r on the GraphCNN's latent vector (default 1; 0: no head)",
    )
    t.add_argument(
        "--pose-warmup",
        type=float,
        metavar="E",
        help="epochs over which L_a's weight ramps up from 0 (default 2; 0: none)",
    )
    t.add_argument(
        "--teacher-forcing",
        type=float,
        metavar="E",
        help="epochs over which the GraphCNN's input hands over from the ground-truth mask and heatmap to the "
        "localizer's (default 10; 0: the localizer's from the start)",
    )
    t.add_argument(
        "--checkpoint-every", type=int, metavar="N", help="also write last.pt every N steps (default 0: once per epoch)"
    )
    t.add_argument("--val-every", type=int, metavar="N", help="validate every N epochs and after the last (default 1)")
    t.add_argument("--no-augment", dest="augment", action="store_false", help="no photometric augmentation")
    t.add_argument(
        "--augment-recipe",
        choices=("strong", "basic"),
        help="photometric augmentation: strong (sim-to-real, the default of pose networks) or basic (the "
        "paper's HSV jitter, the detector's default)",
    )
    t.add_argument(
        "--mask",
        choices=("visib", "full"),
        help="the mask the localizer learns: visib (the visible part, default) or full (the whole "
        "silhouette, occluded parts included; the distance then comes from the completed object)",
    )
    t.add_argument(
        "--roi-shift",
        type=float,
        metavar="F",
        help="training ROI jitter: largest centre shift as a fraction of the ROI side (default 0.1)",
    )
    t.add_argument(
        "--roi-scale",
        type=float,
        metavar="F",
        help="training ROI jitter: largest log2 change of the ROI side (default 0.25, i.e. x0.84-1.19)",
    )
    a = p.add_argument_group("detector architecture (with --detector)")
    a.add_argument(
        "--input-size",
        type=int,
        nargs=2,
        metavar=("W", "H"),
        help="network input width and height, multiples of 8 (default 320 240; images are resized)",
    )
    a.add_argument(
        "--widths",
        type=int,
        nargs=5,
        metavar="C",
        help="channels at strides 2, 4, 8, 16, 32 (default 16 32 64 96 128)",
    )
    a.add_argument(
        "--head-channels", type=int, metavar="C", help="channels of the fused stride-8 map and heads (default 64)"
    )
    r = p.add_argument_group("runtime")
    r.add_argument("--device", choices=("cpu", "cuda"), help="compute device (default cpu)")
    r.add_argument("--workers", type=int, metavar="N", help="data-loading worker processes (default 0)")
    r.add_argument("--threads", type=int, metavar="N", help="torch and native-core threads per process")
    r.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    # Imported here: --help and usage errors stay fast and need no torch.
    from pymeshpose.train import TrainConfig, load_config, train

    run_dir = Path(args.out)
    given = {_FIELDS[k]: v for k, v in vars(args).items() if k in _FIELDS}
    detector_only = sorted(k for k in _DETECTOR_ONLY if k in args)
    if detector_only and not args.detector:
        flags = ", ".join("--" + k.replace("_", "-") for k in detector_only)
        return _fail(f"{flags}: detector options (with --detector); the pose network does not take them")
    if "input_size" in args:
        given["input_width"], given["input_height"] = args.input_size
    if args.detector:
        from pymeshpose.train.detector import DetectorConfig, load_detector_config, train_detector

        pose_only = sorted(k for k in given if k in _POSE_ONLY)
        if pose_only:
            flags = ", ".join("--" + k.replace("_", "-") for k in pose_only)
            return _fail(f"{flags}: pose-network options; the detector does not take them")
        if "obj_id" in given:
            given["obj_ids"] = tuple(given.pop("obj_id"))
        code = _run(args, run_dir, given, DetectorConfig, load_detector_config, train_detector, "--detector ")
        if code == 0:
            print(f"detector: {run_dir / 'detector.pt'}")
        return code
    if "obj_id" in given:
        if len(given["obj_id"]) != 1:
            return _fail(
                f"--obj: a pose network is trained for one object, got {len(given['obj_id'])} "
                "(--detector trains one detector for several)"
            )
        given["obj_id"] = given["obj_id"][0]
    return _run(args, run_dir, given, TrainConfig, load_config, train, "")


# the pose-network flags that mean nothing for the detector, and the other way round
_POSE_ONLY = {
    "roi_size",
    "mesh_vertices",
    "mesh_levels",
    "lambda_m",
    "lambda_p",
    "lambda_r",
    "pose_warmup",
    "teacher_forcing",
    "mask",
    "roi_shift",
    "roi_scale",
}
_DETECTOR_ONLY = {"input_size", "widths", "head_channels"}


def _run(args, run_dir: Path, given: dict, config_type, load_saved, run, flags: str) -> int:
    """Builds the config (a new one from ``given``, or the saved one of ``--resume`` with ``given``
    applied), then ``run(config, run_dir, resume=...)``; the exit code, errors on stderr."""
    import torch

    import pymeshpose
    from pymeshpose.train import CheckpointError, DatasetError

    try:
        if args.resume:
            saved = run_dir / "config.json"
            if not saved.is_file():
                return _fail(f"--resume: {saved} not found; nothing to resume in {run_dir}")
            config = load_saved(saved).replace(**given)
        else:
            config = config_type(**given)
        if config.device.startswith("cuda") and not torch.cuda.is_available():
            return _fail("--device cuda: torch sees no CUDA device (a CPU-only torch build, or no GPU)")
        if "threads" in args:
            pymeshpose.set_num_threads(args.threads)
    except (ValueError, TypeError) as e:
        return _fail(str(e))
    try:
        run(config, run_dir, resume=args.resume)
    except (DatasetError, CheckpointError, FileExistsError) as e:
        return _fail(str(e))
    except FloatingPointError as e:
        print(f"pymeshpose train: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            f"pymeshpose train: interrupted; continue with: pymeshpose train {flags}--out {run_dir} --resume",
            file=sys.stderr,
        )
        return 130
    return 0


def _fail(message: str) -> int:
    print(f"pymeshpose train: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
