"""CPU forward times of the networks, stage by stage, at batch 1 and 8.

Usage: python bench/models.py [--threads 1,2] [--quick] [--json bench/results/models.json]

Stages: the detector on a 640x480 image (resize + network + decoding), the localizer on 128x128
ROIs, the GraphCNN (encoder + mesh decoder, 1000-vertex output mesh of a 3-level hierarchy),
Procrustes, and the whole MeshPoseNet; each in eval mode with BatchNorm folded, under no_grad.
Default model sizes (the constructors' defaults). The mesh is an ellipsoid decimated to 1000
vertices (the hierarchy's default size), so no data is needed.
"""

from __future__ import annotations

import argparse

import torch
import trimesh
from _timing import machine, median_ms, print_table, write_json

import pymeshpose
from pymeshpose.geometry.hierarchy import build_mesh_hierarchy
from pymeshpose.models.detector import CenterNetDetector
from pymeshpose.models.posenet import MeshPoseNet, align_to_canonical

COLUMNS = ["threads", "stage", "batch", "ms", "ms_per_item"]


def _stages(detector, net, can, image, roi, mask, heat, mesh) -> dict:
    return {
        "detector 640x480": lambda: detector.detect(image),
        "localizer": lambda: net.localizer(roi),
        "graphcnn": lambda: net.graphcnn(roi, mask, heat),
        "procrustes": lambda: align_to_canonical(can, mesh),
        "meshposenet (all 3)": lambda: net(roi),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    parser.add_argument("--json", default="bench/results/models.json", help="where to write the JSON")
    args = parser.parse_args(argv)
    repeat = 5 if args.quick else 30
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=50.0)
    h = build_mesh_hierarchy(sphere.vertices * [1.5, 1.0, 0.6], sphere.faces, use_cache=False)
    net = MeshPoseNet.from_hierarchy(h, diameter=150.0).fuse_batchnorm()
    detector = CenterNetDetector(list(range(1, 9))).fuse_batchnorm()
    can = net.canonical
    rows = []
    with torch.no_grad():
        for threads in (int(t) for t in args.threads.split(",")):
            pymeshpose.set_num_threads(threads)
            for b in (1, 8):
                image = torch.rand(b, 3, 480, 640)
                roi = torch.rand(b, 3, net.roi_size, net.roi_size)
                mask, heat = torch.rand(b, 1, net.roi_size, net.roi_size), torch.rand(b, 1, net.roi_size, net.roi_size)
                mesh = net.graphcnn(roi, mask, heat)
                stages = _stages(detector, net, can, image, roi, mask, heat, mesh)
                for name, fn in stages.items():
                    ms = median_ms(fn, repeat=repeat)
                    rows.append({"threads": threads, "stage": name, "batch": b, "ms": ms, "ms_per_item": ms / b})
    print_table(rows, COLUMNS)
    write_json(args.json, {"machine": machine(), "vertices": h.num_vertices, "rows": rows})
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
