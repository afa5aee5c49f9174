"""The options of how an estimator searches an image (detections kept, ROI framings, the score),
shared by ``pymeshpose eval`` and ``pymeshpose predict``."""

from __future__ import annotations

import argparse

#: the PoseEstimator keywords of the flags (flag = "--" + keyword with "-" for "_"; argparse's dest
#: is the keyword itself)
_KEYWORDS = ("detector_threshold", "max_per_object", "roi_shift", "roi_scales", "score")


def add_search_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the flags (each defaults to the estimator's own default)."""
    g = parser.add_argument_group("search (PoseEstimator options; docs/usage.md)")
    g.add_argument(
        "--detector-threshold", type=float, metavar="T", help="keep detections scoring at least T (default 0.3)"
    )
    g.add_argument("--max-per-object", type=int, metavar="N", help="keep each object's N best detections per image")
    g.add_argument(
        "--roi-shift",
        type=float,
        metavar="F",
        help="also try each detection's box moved by +-F of its side along both diagonals (default 0: no)",
    )
    g.add_argument(
        "--roi-scales",
        type=float,
        nargs="+",
        metavar="F",
        help="try each detection's box scaled by these factors (default 1); the best-scoring pose is kept",
    )
    g.add_argument(
        "--score",
        choices=("silhouette", "reconstruction"),
        help="a pose's score: the IoU of its predicted mask and rendered silhouette (default), or the paper's "
        "reconstruction score times the detection score",
    )


def search_options(args: argparse.Namespace) -> dict:
    """The PoseEstimator keywords of the flags given."""
    return {kw: getattr(args, kw) for kw in _KEYWORDS if getattr(args, kw, None) is not None}


def flag_message(message: str) -> str:
    """An estimator's error message about one of these options, in the flag's name."""
    for kw in _KEYWORDS:
        if message.startswith(f"{kw}:"):
            return "--" + kw.replace("_", "-") + message[len(kw) :]
    return message
