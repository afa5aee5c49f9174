"""``pymeshpose synth``: synthesise a BOP-format training split.

Examples::

    # rendered objects with occluders on photographs, 20k images, both cores
    pymeshpose synth --bop-root ../shared/data --dataset lmo --obj 1 --out data/synth \\
        --num-images 20000 --backgrounds ../shared/data/backgrounds
    # train on it: --bop-root data/synth --dataset lmo --split train_synth

    # the paper's LINEMOD data: cut-and-paste of the real training images (BB8's 15% split)
    pymeshpose synth --bop-root data/bop --dataset lm --obj 1 --out data/synth --num-images 10000 \\
        --mode paste --source-split test --linemod-split --backgrounds photos/

Running the same command again with a larger --num-images (or after an interruption) adds only the
missing images. See :func:`pymeshpose.data.synth.synthesize` for the output layout.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def _workers_default() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _parser() -> argparse.ArgumentParser:
    from pymeshpose.data.distractors import Distractors
    from pymeshpose.data.synth import Lighting, Occlusion, PoseRanges

    pose, occ, light, dis = PoseRanges(), Occlusion(), Lighting(), Distractors()
    p = argparse.ArgumentParser(
        prog="pymeshpose synth",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    g = p.add_argument_group("data")
    g.add_argument("--bop-root", required=True, type=Path, help="folder holding the BOP datasets")
    g.add_argument("--dataset", required=True, help="dataset name, e.g. lmo")
    g.add_argument(
        "--obj",
        required=True,
        type=int,
        nargs="+",
        action="extend",
        dest="obj_ids",
        help="target object ids, each rendered once per image (--obj 1 5 6, or --obj repeated)",
    )
    g.add_argument("--out", required=True, type=Path, help="output root (OUT/DATASET/SPLIT is written)")
    g.add_argument("--split", default="train_synth", help="output split name")
    g.add_argument("--num-images", required=True, type=int, help="number of images the split should hold")
    g.add_argument("--backgrounds", type=Path, help="folder of background photographs (default: procedural textures)")
    g.add_argument("--seed", type=int, default=0, help="image i is a function of (seed, i)")
    g.add_argument("--workers", type=int, default=_workers_default(), help="worker processes")
    g.add_argument("--image-ext", choices=(".jpg", ".png"), default=".jpg", help="rgb image format")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = p.add_argument_group("mode")
    g.add_argument(
        "--mode",
        choices=("render", "paste"),
        default="render",
        help="render: rendered objects; paste: cut-and-paste of real instances of --source-split",
    )
    g.add_argument("--source-split", help="source split: GT poses (render) or masked instances (paste)")
    g.add_argument(
        "--source-images",
        type=Path,
        help="JSON file of the source images to use: a list of [scene_id, im_id], or a split file "
        "({'train': [...], ...}, see --source-part)",
    )
    g.add_argument("--source-part", default="train", help="key of --source-images to use when it is a split file")
    g.add_argument(
        "--linemod-split",
        action="store_true",
        help="use the training part of BB8's LINEMOD split of --source-split (15%%, poses > pi/12 apart; "
        "one object) and save the split as OUT/DATASET/SPLIT/linemod_split.json",
    )
    g.add_argument("--reposition", action="store_true", help="paste: move instances (pose adjusted exactly)")
    g.add_argument("--min-visib", type=float, default=0.1, help="paste: smallest visib_fract of a pasted instance")
    g = p.add_argument_group("poses (render mode)")
    g.add_argument("--distance", nargs=2, type=float, default=pose.distance, metavar=("MIN", "MAX"), help="mm")
    g.add_argument("--azimuth", nargs=2, type=float, default=pose.azimuth_deg, metavar=("MIN", "MAX"), help="degrees")
    g.add_argument(
        "--elevation",
        nargs=2,
        type=float,
        default=pose.elevation_deg,
        metavar=("MIN", "MAX"),
        help="degrees above the model's xy plane",
    )
    g.add_argument("--inplane", nargs=2, type=float, default=pose.inplane_deg, metavar=("MIN", "MAX"), help="degrees")
    g.add_argument(
        "--inside",
        type=float,
        default=pose.inside,
        help="share of the projected bounding radius kept inside the image (1: whole object)",
    )
    g = p.add_argument_group("occlusion and lighting")
    g.add_argument(
        "--occluders",
        nargs=2,
        type=int,
        default=occ.objects,
        metavar=("MIN", "MAX"),
        help="occluding dataset objects per image (render mode)",
    )
    g.add_argument(
        "--occluder-obj",
        type=int,
        action="append",
        dest="occluder_ids",
        help="object that may occlude (repeat; default: every non-target object)",
    )
    g.add_argument(
        "--shapes",
        nargs=2,
        type=int,
        default=occ.shapes,
        metavar=("MIN", "MAX"),
        help="random occluding 2D shapes per image",
    )
    g.add_argument("--ambient", nargs=2, type=float, default=light.ambient, metavar=("MIN", "MAX"))
    g.add_argument("--diffuse", nargs=2, type=float, default=light.diffuse, metavar=("MIN", "MAX"))
    g.add_argument(
        "--distractors",
        nargs=2,
        type=int,
        default=dis.count,
        metavar=("MIN", "MAX"),
        help="random 3D shapes rendered among the objects, never annotated (render mode)",
    )
    g.add_argument(
        "--distractor-size",
        nargs=2,
        type=float,
        default=dis.diameter,
        metavar=("MIN", "MAX"),
        help="distractors' bounding-sphere diameter, mm",
    )
    return p


def _source_images(args) -> list | None:
    from pymeshpose.data.bop import load_json

    if args.source_images is None:
        return None
    content = load_json(args.source_images)
    if isinstance(content, dict):
        if args.source_part not in content:
            raise ValueError(
                f"--source-images: {args.source_images} has no key {args.source_part!r} (keys: {sorted(content)})"
            )
        content = content[args.source_part]
    if not isinstance(content, list) or not all(isinstance(k, list) and len(k) == 2 for k in content):
        raise ValueError(f"--source-images: expected a list of [scene_id, im_id] pairs in {args.source_images}")
    return content


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from pymeshpose.data.distractors import Distractors
    from pymeshpose.data.splits import linemod_split, save_split
    from pymeshpose.data.synth import Lighting, Occlusion, PoseRanges, synthesize

    try:
        poses = PoseRanges(
            distance=tuple(args.distance),
            azimuth_deg=tuple(args.azimuth),
            elevation_deg=tuple(args.elevation),
            inplane_deg=tuple(args.inplane),
            inside=args.inside,
        )
        occlusion = Occlusion(objects=tuple(args.occluders), shapes=tuple(args.shapes))
        lighting = Lighting(ambient=tuple(args.ambient), diffuse=tuple(args.diffuse))
        distractors = Distractors(count=tuple(args.distractors), diameter=tuple(args.distractor_size))
        source_images = _source_images(args)
        if args.linemod_split:
            if args.source_split is None or len(args.obj_ids) != 1:
                raise ValueError("--linemod-split: needs --source-split and exactly one --obj")
            if source_images is not None:
                raise ValueError("--linemod-split: chooses the source images itself; drop --source-images")
            split = linemod_split(args.bop_root, args.dataset, args.source_split, args.obj_ids[0], seed=args.seed)
            save_split(args.out / args.dataset / args.split / "linemod_split.json", split)
            source_images = split["train"]
        path = synthesize(
            args.bop_root,
            args.dataset,
            args.obj_ids,
            args.out,
            args.num_images,
            split=args.split,
            mode=args.mode,
            backgrounds=args.backgrounds,
            seed=args.seed,
            workers=args.workers,
            source_split=args.source_split,
            source_images=source_images,
            poses=poses,
            occlusion=occlusion,
            lighting=lighting,
            distractors=distractors,
            occluder_ids=args.occluder_ids,
            reposition=args.reposition,
            min_visib=args.min_visib,
            image_ext=args.image_ext,
            progress=not args.no_progress,
        )
    except (ValueError, FileNotFoundError, TypeError) as e:
        print(f"pymeshpose synth: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path} (read it with --bop-root {args.out} --dataset {args.dataset} --split {args.split})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
