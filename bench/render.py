"""Benchmark of the CPU rasteriser (pymeshpose.render) against trimesh ray casting, in the same run.

Usage: python bench/render.py [--threads 1,2] [--quick] [--json bench/results/render.json]

Frames are 640x480 with the K and GT poses of LM-O test image 102 (scene 2):
  ape       obj_000001, 5841 vertices / 11678 faces: the LM-O model closest to 10k faces, as is (not
            decimated), at its GT pose (about 47 x 44 px)
  driller   obj_000008, 25306 faces, GT pose (about 63 x 131 px)
  close-up  the ape 150 mm from the camera, filling most of the frame (per-pixel cost)
  scene     all 8 annotated objects of the image, 213k faces
Modes: rgb+depth+ids and depth+ids (``render``, fresh output arrays), rgb+depth+ids into
preallocated arrays (``render(..., out=...)``), and masks (``render_masks``: one occlusion pass plus
one pass per object, with BOP's scene_gt_info statistics).
Target (from the issue): one 640x480 frame of a ~10k-face model in <= 5 ms on one core (the ape's
render rows); ``ok`` compares the wall-clock median (ours_ms), cpu_ms is the process CPU time
(one-thread rows).
Reference: trimesh ray casting (rtree, no embree) of the same frame, the depth and mask a user gets
without a rasteriser; it casts the rays of every 8th pixel in each direction and the time is scaled
by 64 to the full frame (rays that miss the mesh are cheaper, so this is about the cost of a frame).
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

import numpy as np
import trimesh
from _timing import machine, median_ms, print_table, write_json

import pymeshpose
from pymeshpose.render import Rendering, RenderObject, render, render_masks

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "lmo"
IM_ID = "102"
H, W = 480, 640
TARGET_MS = 5.0
STRIDE = 8
COLUMNS = ["threads", "case", "faces", "mode", "ours_ms", "cpu_ms", "target_ms", "ok", "ref", "ref_ms", "speedup"]


def cpu_median_ms(fn, repeat: int) -> float:
    """Median process CPU time of ``fn()`` in ms: on a shared machine it stays near the quiet-machine
    wall time while the wall time grows with the load (one-thread runs only)."""
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append((time.process_time() - t0) * 1e3)
    return float(np.median(times))


def load_scene() -> tuple[dict[int, RenderObject], np.ndarray]:
    scene = DATA / "test" / "000002"
    gts = json.loads((scene / "scene_gt.json").read_text())[IM_ID]
    K = np.reshape(json.loads((scene / "scene_camera.json").read_text())[IM_ID]["cam_K"], (3, 3))
    objects = {}
    for gt in gts:
        mesh = trimesh.load(DATA / "models" / f"obj_{gt['obj_id']:06d}.ply", process=False)
        objects[gt["obj_id"]] = RenderObject(
            np.asarray(mesh.vertices, np.float32),
            np.asarray(mesh.faces, np.int64),
            np.reshape(gt["cam_R_m2c"], (3, 3)),
            np.asarray(gt["cam_t_m2c"], float),
            colors=mesh.visual.vertex_colors,
        )
    return objects, K


def ray_cast_ms(objects: list[RenderObject], K: np.ndarray) -> float:
    """Full-frame time of trimesh ray casting, from the rays of every STRIDE-th pixel."""
    parts = [np.asarray(o.vertices, float) @ np.asarray(o.R).T + np.asarray(o.t) for o in objects]
    offsets = np.cumsum([0] + [len(p) for p in parts])
    faces = np.concatenate([o.faces + off for o, off in zip(objects, offsets)])
    jj, ii = np.meshgrid(np.arange(STRIDE // 2, W, STRIDE), np.arange(STRIDE // 2, H, STRIDE))
    d = np.stack([(jj - K[0, 2]) / K[0, 0], (ii - K[1, 2]) / K[1, 1], np.ones(jj.shape)], axis=-1).reshape(-1, 3)
    t0 = time.perf_counter()
    mesh = trimesh.Trimesh(np.concatenate(parts), faces, process=False)
    mesh.ray.intersects_first(np.zeros_like(d), d)
    return (time.perf_counter() - t0) * 1e3 * STRIDE * STRIDE


def cases(objects: dict[int, RenderObject], K: np.ndarray) -> list[tuple[str, list[RenderObject]]]:
    ape = objects[1]
    close = RenderObject(
        ape.vertices,
        ape.faces,
        ape.R,
        np.array([0.0, 0.0, 150.0]) - np.asarray(ape.R) @ np.asarray(ape.vertices).mean(axis=0),
        colors=ape.colors,
    )
    return [("ape", [ape]), ("driller", [objects[8]]), ("close-up", [close]), ("scene", list(objects.values()))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, reference for the ape only")
    parser.add_argument("--json", default="bench/results/render.json", help="where to write the JSON")
    args = parser.parse_args(argv)
    objects, K = load_scene()
    repeat, min_time = (5, 0.0) if args.quick else (30, 0.5)
    out = Rendering(np.empty((H, W, 3), np.uint8), np.empty((H, W), np.float32), np.empty((H, W), np.int32))
    modes = {
        "rgb+depth+ids": lambda objs: render(objs, K, H, W),
        "depth+ids": lambda objs: render(objs, K, H, W, outputs=("depth", "ids")),
        "rgb+depth+ids out=": lambda objs: render(objs, K, H, W, out=out),
        "masks": lambda objs: render_masks(objs, K, H, W),
    }
    ref_ms = {}
    for name, objs in cases(objects, K):
        if name == "ape" or not args.quick:
            ref_ms[name] = ray_cast_ms(objs, K)
    rows = []
    for threads in (int(t) for t in args.threads.split(",")):
        pymeshpose.set_num_threads(threads)
        for name, objs in cases(objects, K):
            faces = sum(len(o.faces) for o in objs)
            for mode, fn in modes.items():
                frame = functools.partial(fn, objs)
                ours = median_ms(frame, repeat=repeat, warmup=2, min_time_s=min_time)
                cpu = cpu_median_ms(frame, repeat) if threads == 1 else None
                ref = ref_ms.get(name) if mode.startswith("depth") else None
                target = TARGET_MS if name == "ape" and mode != "masks" else None
                rows.append(
                    {
                        "threads": threads,
                        "case": name,
                        "faces": faces,
                        "mode": mode,
                        "ours_ms": ours,
                        "cpu_ms": cpu,
                        "target_ms": target,
                        "ok": None if target is None else bool(ours <= target),
                        "ref": "trimesh ray cast" if ref is not None else None,
                        "ref_ms": ref,
                        "speedup": None if ref is None else ref / ours,
                    }
                )
    print_table(rows, COLUMNS)
    write_json(
        args.json, {"machine": machine(), "image": [H, W], "target_ms": TARGET_MS, "ref_stride": STRIDE, "rows": rows}
    )
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
