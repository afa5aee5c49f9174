"""Benchmark of synthetic data generation: images per second for LM-O object 1 on photographs with occluders.

Usage: python bench/synth.py [--bop-root ../shared/data] [--num-images 120] [--workers 1,2]
                             [--json bench/results/synth.json]

Rows: the median time to make one image in this process (scene only, and scene + writing its files),
then the throughput of a whole run (``run_generator``: pool start-up, generation, writing, the
final JSON merge) with 1 and 2 worker processes. Each worker makes whole images with one thread.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from _timing import machine, median_ms, print_table, write_json

import pymeshpose
from pymeshpose.data.bop import load_camera, load_models_info
from pymeshpose.data.objects import ObjectModel
from pymeshpose.data.synth import Backgrounds, Occlusion, RenderedScenes, run_generator
from pymeshpose.data.synth.writer import _write_image

COLUMNS = ["case", "workers", "images", "ms_per_image", "images_per_s"]


def _generator(bop_root: Path, seed: int = 0) -> RenderedScenes:
    lmo = bop_root / "lmo"
    camera = load_camera(lmo / "camera.json")
    objects = {
        o: ObjectModel.from_bop(lmo / "models", o) for o in load_models_info(lmo / "models" / "models_info.json")
    }
    bg = Backgrounds(camera["width"], camera["height"], bop_root / "backgrounds")
    return RenderedScenes(
        objects,
        [1],
        camera["K"],
        camera["width"],
        camera["height"],
        bg,
        occlusion=Occlusion(objects=(1, 2), shapes=(0, 2)),
        seed=seed,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bop-root", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")
    parser.add_argument("--num-images", type=int, default=120, help="images per whole-run measurement")
    parser.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    parser.add_argument("--json", default="bench/results/synth.json", help="where to write the JSON")
    args = parser.parse_args(argv)
    gen = _generator(args.bop_root)
    for i in range(len(gen.backgrounds)):  # decode every photograph once, as a long run does
        gen.backgrounds._load(i)
    rows = []
    pymeshpose.set_num_threads(1)
    counter = iter(range(10**9))
    ms = median_ms(lambda: gen(next(counter)), repeat=15, warmup=2)
    rows.append(
        {"case": "scene (in process)", "workers": 1, "images": 15, "ms_per_image": ms, "images_per_s": 1e3 / ms}
    )
    with tempfile.TemporaryDirectory() as tmp:
        ms = median_ms(
            lambda: _write_image(Path(tmp), next(counter) % 1000, gen(next(counter)), ".jpg", 95),
            repeat=15,
            warmup=2,
        )
    rows.append({"case": "scene + write jpg", "workers": 1, "images": 15, "ms_per_image": ms, "images_per_s": 1e3 / ms})
    for workers in (int(w) for w in args.workers.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            run_generator(
                gen, Path(tmp) / "warm", 2 * workers, workers=workers, progress=False
            )  # starts the forkserver
            t0 = time.perf_counter()
            run_generator(gen, Path(tmp) / "run", args.num_images, workers=workers, progress=False)
            dt = time.perf_counter() - t0
        rows.append(
            {
                "case": "whole run (jpg)",
                "workers": workers,
                "images": args.num_images,
                "ms_per_image": 1e3 * dt / args.num_images,
                "images_per_s": args.num_images / dt,
            }
        )
    print_table(rows, COLUMNS)
    write_json(
        args.json,
        {
            "machine": machine(),
            "objects": "lmo obj 1 + 1-2 occluding objects, 0-2 shapes, photographs",
            "image_size": [gen.width, gen.height],
            "rows": rows,
            "median_visib_fract": float(np.median([gen(i).instances[0].gt_info["visib_fract"] for i in range(20)])),
        },
    )
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
